//! The hold-frame rule, for references whose data gives no hold frame (MM-Conv's non-pointing
//! references, or live input). The same function serves offline evaluation and the stages.
//!
//! Rule: within the phrase window widened by 0.5 s on each side (the head and body window),
//! take the frame where either wrist reaches farthest from its shoulder horizontally, as a
//! fraction of the arm's length (a pointing arm reaches out; a hanging arm does not). Ties go
//! to the earliest frame. If no arm reaches out by at least [`MIN_REACH`] of its length, there
//! is no stroke to find: the hold frame is the middle of the phrase.

use crate::dataset::Motion;
use crate::skeleton::joint;

/// Horizontal reach, as a fraction of arm length, below which an arm counts as at rest.
pub const MIN_REACH: f32 = 0.25;

/// Seconds added before and after the phrase window.
pub const WINDOW_PAD_S: f64 = 0.5;

/// Horizontal wrist-from-shoulder distance over arm length, for one arm at one frame.
pub fn horizontal_reach(
    motion: &Motion,
    t: usize,
    shoulder: usize,
    elbow: usize,
    wrist: usize,
) -> f32 {
    let s = motion.joint(t, shoulder);
    let e = motion.joint(t, elbow);
    let w = motion.joint(t, wrist);
    let length = (e - s).norm() + (w - e).norm();
    if length < 1e-6 {
        return 0.0;
    }
    let d = w - s;
    (d.x * d.x + d.z * d.z).sqrt() / length
}

/// The hold frame of a reference whose phrase spans `phrase_start..phrase_end` seconds.
/// Always a valid frame index for a non-empty motion.
pub fn hold_frame_rule(motion: &Motion, phrase_start: f64, phrase_end: f64) -> usize {
    if motion.frames == 0 {
        return 0;
    }
    let last = motion.frames - 1;
    let to_frame = |s: f64| ((s * motion.fps).round().max(0.0) as usize).min(last);
    let lo = to_frame(phrase_start - WINDOW_PAD_S);
    let hi = to_frame(phrase_end + WINDOW_PAD_S);
    let mut best = (lo, f32::MIN);
    for t in lo..=hi {
        let r = horizontal_reach(motion, t, joint::SHOULDER_R, joint::ELBOW_R, joint::WRIST_R).max(
            horizontal_reach(motion, t, joint::SHOULDER_L, joint::ELBOW_L, joint::WRIST_L),
        );
        if r > best.1 {
            best = (t, r);
        }
    }
    if best.1 >= MIN_REACH {
        best.0
    } else {
        to_frame(0.5 * (phrase_start + phrase_end))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 22-joint body with arms hanging, except the right arm pointing forward at `point_at`.
    fn motion(frames: usize, point_at: Option<usize>) -> Motion {
        let joints = 22;
        let mut data = vec![0.0f32; frames * joints * 3];
        for t in 0..frames {
            let mut set = |j: usize, p: [f32; 3]| {
                let i = (t * joints + j) * 3;
                data[i..i + 3].copy_from_slice(&p);
            };
            set(joint::SHOULDER_R, [-0.2, 1.4, 0.0]);
            set(joint::SHOULDER_L, [0.2, 1.4, 0.0]);
            set(joint::ELBOW_L, [0.2, 1.1, 0.0]);
            set(joint::WRIST_L, [0.2, 0.85, 0.0]);
            if point_at == Some(t) {
                set(joint::ELBOW_R, [-0.2, 1.4, 0.3]);
                set(joint::WRIST_R, [-0.2, 1.4, 0.55]);
            } else {
                set(joint::ELBOW_R, [-0.2, 1.1, 0.0]);
                set(joint::WRIST_R, [-0.2, 0.85, 0.0]);
            }
        }
        Motion {
            fps: 30.0,
            joints,
            frames,
            first: 0,
            data: data.into(),
        }
    }

    #[test]
    fn finds_the_reaching_frame() {
        assert_eq!(hold_frame_rule(&motion(100, Some(42)), 1.2, 1.6), 42);
    }

    #[test]
    fn without_a_gesture_takes_the_phrase_middle() {
        assert_eq!(hold_frame_rule(&motion(100, None), 1.0, 2.0), 45);
    }

    #[test]
    fn ignores_reaches_outside_the_window() {
        // The stroke at frame 10 is more than 0.5 s before a phrase starting at 2 s.
        assert_eq!(hold_frame_rule(&motion(100, Some(10)), 2.0, 2.4), 66);
    }

    #[test]
    fn clips_to_the_recording() {
        let m = motion(20, None);
        assert_eq!(hold_frame_rule(&m, 5.0, 6.0), 19);
        let empty = Motion {
            fps: 30.0,
            joints: 22,
            frames: 0,
            first: 0,
            data: Vec::new().into(),
        };
        assert_eq!(hold_frame_rule(&empty, 0.0, 1.0), 0);
    }
}
