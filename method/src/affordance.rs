//! Temporal angular affordance: how much each body channel points at each object.
//!
//! Channels: right arm, left arm (ray elbow -> wrist, from the wrist), head (facing, from the
//! eye midpoint), body (hips facing, horizontal, from the pelvis). The score of a channel for
//! an object at one frame is `exp(-theta^2 / 2 sigma^2)`, theta the angle between the channel's
//! direction and the vector from its origin to the object's centroid; sigma 15 degrees for each
//! arm, 30 for the head, 45 for the body (the paper's). Pooling: arms over the hold frame +-10
//! frames at 30 fps (+-1/3 s at other rates), max and mean; head over the phrase window widened
//! by 0.5 s each side, max; body over the same window, mean. Six features per object.
//!
//! Defined everywhere: a frame whose direction has no length (or whose object sits at the
//! origin) scores 0; a window that falls entirely outside the recording gives 0; windows are
//! clipped to the recording.

use crate::dataset::Motion;
use crate::geometry::{Vec3, angle_between};
use crate::skeleton::{JointLayout, joint};

/// Number of affordance features per object.
pub const FEATURES: usize = 6;
/// Names of the features, in order.
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "r_arm_max",
    "r_arm_mean",
    "l_arm_max",
    "l_arm_mean",
    "head_max",
    "body_mean",
];

/// The paper's tuning widths, degrees.
pub const SIGMA_ARM_DEG: f32 = 15.0;
pub const SIGMA_HEAD_DEG: f32 = 30.0;
pub const SIGMA_BODY_DEG: f32 = 45.0;
/// The arm window's half-width at 30 fps.
pub const ARM_HALF_WINDOW_FRAMES_AT_30: f64 = 10.0;
/// Padding of the head and body window around the phrase, seconds.
pub const PHRASE_PAD_S: f64 = 0.5;
/// How far the eyes sit above the line from the head joint forward, in an SMPL-like head: the
/// eye midpoint is 0.04 m above and 0.085 m ahead of the head joint (atan(0.04/0.085)). The
/// head's facing is the head-to-eyes direction turned down by this angle about the eye line.
pub const EYE_TILT_DEG: f32 = 25.2;

/// Score of an angle for a tuning width.
pub fn angular_score(theta_rad: f32, sigma_deg: f32) -> f32 {
    let s = sigma_deg.to_radians();
    (-(theta_rad * theta_rad) / (2.0 * s * s)).exp()
}

/// A channel's origin and direction at one frame; `None` when the direction is undefined.
pub type Ray = Option<(Vec3, Vec3)>;

/// The arm ray: from the wrist, along elbow -> wrist.
pub fn arm_ray(m: &Motion, t: usize, elbow: usize, wrist: usize) -> Ray {
    let (e, w) = (m.joint(t, elbow), m.joint(t, wrist));
    let d = w - e;
    (d.norm() > 1e-6).then(|| (w, d.normalize()))
}

/// The head ray. SMPL-X: from the eye midpoint, along head -> eyes turned down by
/// [`EYE_TILT_DEG`] about the eye line. SMPL (22 joints, no eyes): from the head joint, along the
/// horizontal normal of the shoulder line (the upper body's facing), an approximation.
pub fn head_ray(m: &Motion, t: usize, layout: JointLayout) -> Ray {
    let head = m.joint(t, joint::HEAD);
    if layout.has_eyes() && m.joints > joint::EYE_R {
        let (l, r) = (m.joint(t, joint::EYE_L), m.joint(t, joint::EYE_R));
        let mid = (l + r) * 0.5;
        let v = mid - head;
        let axis = l - r;
        if v.norm() < 1e-6 || axis.norm() < 1e-6 {
            return None;
        }
        // Rotating about the left-pointing eye line by +tilt turns forward-up to forward.
        let rot = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(axis),
            EYE_TILT_DEG.to_radians(),
        );
        let d = rot * v.normalize();
        Some((mid, d))
    } else {
        let across = m.joint(t, joint::SHOULDER_L) - m.joint(t, joint::SHOULDER_R);
        let f = across.cross(&Vec3::y());
        let f = Vec3::new(f.x, 0.0, f.z);
        (f.norm() > 1e-6).then(|| (head, f.normalize()))
    }
}

/// The body ray: from the pelvis, along the horizontal normal of the hip line.
pub fn body_ray(m: &Motion, t: usize) -> Ray {
    let across = m.joint(t, joint::HIP_L) - m.joint(t, joint::HIP_R);
    let f = across.cross(&Vec3::y());
    let f = Vec3::new(f.x, 0.0, f.z);
    (f.norm() > 1e-6).then(|| (m.joint(t, joint::PELVIS), f.normalize()))
}

fn score(ray: Ray, target: &Vec3, sigma_deg: f32) -> f32 {
    match ray {
        Some((origin, dir)) => {
            angle_between(&dir, &(target - origin)).map_or(0.0, |a| angular_score(a, sigma_deg))
        }
        None => 0.0,
    }
}

/// The frames of a window `[lo, hi]` (seconds or frames already converted) clipped to the
/// recording; empty when it lies entirely outside.
fn clip(lo: i64, hi: i64, frames: usize) -> std::ops::Range<usize> {
    let n = frames as i64;
    let a = lo.max(0);
    let b = (hi + 1).min(n);
    if a >= b { 0..0 } else { a as usize..b as usize }
}

/// The arm window around a hold frame.
pub fn arm_window(m: &Motion, hold: usize) -> std::ops::Range<usize> {
    let half = (ARM_HALF_WINDOW_FRAMES_AT_30 / 30.0 * m.fps).round() as i64;
    clip(hold as i64 - half, hold as i64 + half, m.frames)
}

/// The head and body window around a phrase.
pub fn phrase_window(m: &Motion, phrase_start: f64, phrase_end: f64) -> std::ops::Range<usize> {
    let lo = ((phrase_start - PHRASE_PAD_S) * m.fps).round() as i64;
    let hi = ((phrase_end + PHRASE_PAD_S) * m.fps).round() as i64;
    clip(lo, hi, m.frames)
}

/// Every frame a reference's features read, first to last (for online stages, which score a
/// reference once these frames have come, and only if none of them is missing): the arm
/// window around the hold frame and the head and body window around the phrase. Without a
/// hold frame, the hold-frame rule reads the phrase window widened by `hold::WINDOW_PAD_S`
/// and may pick any frame of it, so the arm window around every one of them counts.
pub fn needed_frames(
    fps: f64,
    hold: Option<usize>,
    phrase_start: f64,
    phrase_end: f64,
) -> std::ops::RangeInclusive<usize> {
    let half = (ARM_HALF_WINDOW_FRAMES_AT_30 / 30.0 * fps).round() as i64;
    let frame = |s: f64| (s * fps).round() as i64;
    let (hold_lo, hold_hi) = match hold {
        Some(h) => (h as i64, h as i64),
        None => (
            frame(phrase_start - crate::hold::WINDOW_PAD_S),
            frame(phrase_end + crate::hold::WINDOW_PAD_S),
        ),
    };
    let lo = (hold_lo - half)
        .min(frame(phrase_start - PHRASE_PAD_S))
        .max(0);
    let hi = (hold_hi + half)
        .max(frame(phrase_end + PHRASE_PAD_S))
        .max(0);
    lo as usize..=hi.max(lo) as usize
}

/// The six features of every target, for one reference.
pub fn features(
    m: &Motion,
    layout: JointLayout,
    hold: usize,
    phrase_start: f64,
    phrase_end: f64,
    targets: &[Vec3],
) -> Vec<[f32; FEATURES]> {
    let arm = arm_window(m, hold);
    let phrase = phrase_window(m, phrase_start, phrase_end);
    let r_rays: Vec<Ray> = arm
        .clone()
        .map(|t| arm_ray(m, t, joint::ELBOW_R, joint::WRIST_R))
        .collect();
    let l_rays: Vec<Ray> = arm
        .clone()
        .map(|t| arm_ray(m, t, joint::ELBOW_L, joint::WRIST_L))
        .collect();
    let h_rays: Vec<Ray> = phrase.clone().map(|t| head_ray(m, t, layout)).collect();
    let b_rays: Vec<Ray> = phrase.clone().map(|t| body_ray(m, t)).collect();
    let pool = |rays: &[Ray], target: &Vec3, sigma: f32| -> (f32, f32) {
        if rays.is_empty() {
            return (0.0, 0.0);
        }
        let mut max = 0.0f32;
        let mut sum = 0.0f32;
        for r in rays {
            let s = score(*r, target, sigma);
            max = max.max(s);
            sum += s;
        }
        (max, sum / rays.len() as f32)
    };
    targets
        .iter()
        .map(|c| {
            let (r_max, r_mean) = pool(&r_rays, c, SIGMA_ARM_DEG);
            let (l_max, l_mean) = pool(&l_rays, c, SIGMA_ARM_DEG);
            let (h_max, _) = pool(&h_rays, c, SIGMA_HEAD_DEG);
            let (_, b_mean) = pool(&b_rays, c, SIGMA_BODY_DEG);
            [r_max, r_mean, l_max, l_mean, h_max, b_mean]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A still body facing +z at the origin; the right forearm along `dir` from the elbow at
    /// (-0.2, 1.3, 0.2).
    fn body(frames: usize, joints: usize, dir: Vec3) -> Motion {
        let mut data = vec![0.0f32; frames * joints * 3];
        let mut set = |t: usize, j: usize, p: Vec3| {
            let i = (t * joints + j) * 3;
            data[i..i + 3].copy_from_slice(&[p.x, p.y, p.z]);
        };
        for t in 0..frames {
            set(t, joint::PELVIS, Vec3::new(0.0, 0.9, 0.0));
            set(t, joint::HIP_L, Vec3::new(0.07, 0.85, 0.0));
            set(t, joint::HIP_R, Vec3::new(-0.07, 0.85, 0.0));
            set(t, joint::SHOULDER_L, Vec3::new(0.17, 1.35, 0.0));
            set(t, joint::SHOULDER_R, Vec3::new(-0.17, 1.35, 0.0));
            set(t, joint::HEAD, Vec3::new(0.0, 1.5, 0.02));
            let elbow = Vec3::new(-0.2, 1.3, 0.2);
            set(t, joint::ELBOW_R, elbow);
            set(t, joint::WRIST_R, elbow + dir.normalize() * 0.25);
            set(t, joint::ELBOW_L, Vec3::new(0.2, 1.1, 0.0));
            set(t, joint::WRIST_L, Vec3::new(0.2, 0.85, 0.0));
            if joints > joint::EYE_R {
                set(t, joint::EYE_L, Vec3::new(0.032, 1.54, 0.105));
                set(t, joint::EYE_R, Vec3::new(-0.032, 1.54, 0.105));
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

    fn wrist(m: &Motion) -> Vec3 {
        m.joint(0, joint::WRIST_R)
    }

    #[test]
    fn an_object_on_the_arm_ray_scores_one() {
        let m = body(40, 55, Vec3::new(0.0, 0.0, 1.0));
        let target = wrist(&m) + Vec3::new(0.0, 0.0, 2.0);
        let f = features(&m, JointLayout::SmplX55, 20, 0.3, 0.6, &[target]);
        assert!(
            (f[0][0] - 1.0).abs() < 1e-6 && (f[0][1] - 1.0).abs() < 1e-6,
            "{:?}",
            f[0]
        );
    }

    #[test]
    fn fifteen_degrees_off_an_arm_ray_scores_exp_minus_half() {
        let m = body(40, 55, Vec3::new(0.0, 0.0, 1.0));
        let a = 15f32.to_radians();
        let target = wrist(&m) + Vec3::new(a.sin(), 0.0, a.cos()) * 3.0;
        let f = features(&m, JointLayout::SmplX55, 20, 0.3, 0.6, &[target]);
        assert!((f[0][0] - (-0.5f32).exp()).abs() < 1e-5, "{}", f[0][0]);
    }

    #[test]
    fn head_and_body_use_their_widths() {
        let m = body(40, 55, Vec3::new(0.0, 0.0, 1.0));
        // Straight ahead of the eyes: head scores 1; the body ray is horizontal from the pelvis.
        let eyes = (m.joint(0, joint::EYE_L) + m.joint(0, joint::EYE_R)) * 0.5;
        let ahead = eyes + Vec3::new(0.0, 0.0, 3.0);
        let f = features(&m, JointLayout::SmplX55, 20, 0.3, 0.6, &[ahead]);
        assert!((f[0][4] - 1.0).abs() < 1e-3, "head {}", f[0][4]);
        let pelvis = m.joint(0, joint::PELVIS);
        let a = 45f32.to_radians();
        let side = pelvis + Vec3::new(a.sin(), 0.0, a.cos()) * 2.0;
        let f = features(&m, JointLayout::SmplX55, 20, 0.3, 0.6, &[side]);
        assert!((f[0][5] - (-0.5f32).exp()).abs() < 1e-5, "body {}", f[0][5]);
    }

    #[test]
    fn smpl22_head_faces_with_the_shoulders() {
        let m = body(40, 22, Vec3::new(0.0, 0.0, 1.0));
        let head = m.joint(0, joint::HEAD);
        let f = features(
            &m,
            JointLayout::Smpl22,
            20,
            0.3,
            0.6,
            &[head + Vec3::new(0.0, 0.0, 2.0)],
        );
        assert!((f[0][4] - 1.0).abs() < 1e-5, "{}", f[0][4]);
    }

    #[test]
    fn windows_are_clipped_and_outside_gives_zero() {
        let m = body(40, 55, Vec3::new(0.0, 0.0, 1.0));
        assert_eq!(arm_window(&m, 2), 0..13);
        assert_eq!(arm_window(&m, 39), 29..40);
        assert_eq!(phrase_window(&m, 100.0, 101.0), 0..0);
        let target = wrist(&m) + Vec3::new(0.0, 0.0, 2.0);
        let f = features(&m, JointLayout::SmplX55, 500, 100.0, 101.0, &[target]);
        assert_eq!(f[0], [0.0; FEATURES]);
    }

    #[test]
    fn arm_window_scales_with_the_frame_rate() {
        let mut m = body(100, 22, Vec3::new(0.0, 0.0, 1.0));
        m.fps = 20.0;
        assert_eq!(
            arm_window(&m, 50),
            43..58,
            "+-1/3 s at 20 fps is +-7 frames"
        );
    }

    #[test]
    fn zero_length_direction_scores_zero_not_nan() {
        let mut m = body(10, 55, Vec3::new(0.0, 0.0, 1.0));
        // Collapse the right forearm and the hips.
        for t in 0..m.frames {
            for (from, to) in [
                (joint::ELBOW_R, joint::WRIST_R),
                (joint::HIP_R, joint::HIP_L),
            ] {
                let i = (t * m.joints + from) * 3;
                let j = (t * m.joints + to) * 3;
                let p = [m.data[i], m.data[i + 1], m.data[i + 2]];
                m.data[j..j + 3].copy_from_slice(&p);
            }
        }
        let f = features(
            &m,
            JointLayout::SmplX55,
            5,
            0.0,
            0.2,
            &[Vec3::new(1.0, 1.0, 1.0), m.joint(0, joint::WRIST_R)],
        );
        for row in &f {
            assert!(row.iter().all(|v| v.is_finite()), "{row:?}");
            assert_eq!((row[0], row[1], row[5]), (0.0, 0.0, 0.0));
        }
    }

    #[test]
    fn needed_frames_cover_both_windows_and_the_hold_rule() {
        // Hold 100 at 30 fps: arm 90..=110; phrase 2-3 s widened by 0.5 s: 45..=105.
        assert_eq!(needed_frames(30.0, Some(100), 2.0, 3.0), 45..=110);
        assert_eq!(*needed_frames(30.0, Some(10), 1.0, 5.0).end(), 165);
        // No hold: the rule may pick any frame of 45..=105, so the arm window reaches 35..=115.
        assert_eq!(needed_frames(30.0, None, 2.0, 3.0), 35..=115);
        // Clipped at the recording's start.
        assert_eq!(*needed_frames(30.0, Some(3), 0.1, 0.2).start(), 0);
    }

    /// What lets a stage that joins late, or saw a gap, score some references exactly: the
    /// features (and the hold-frame rule) read no frame outside `needed_frames`.
    #[test]
    fn frames_outside_needed_frames_do_not_change_the_features() {
        use crate::hold::hold_frame_rule;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..40 {
            let mut m = body(240, 55, Vec3::new(0.3, 0.1, 1.0));
            for v in m.data.iter_mut() {
                *v += rng.random_range(-0.05f32..0.05);
            }
            let ps = rng.random_range(0.5..5.0);
            let pe = ps + rng.random_range(0.1..2.0);
            let hold = (case % 2 == 0).then(|| rng.random_range(0..240usize));
            let targets = [Vec3::new(1.0, 1.0, 2.0), Vec3::new(-1.0, 0.5, 3.0)];
            let score = |m: &Motion| {
                let h = hold.unwrap_or_else(|| hold_frame_rule(m, ps, pe));
                (h, features(m, JointLayout::SmplX55, h, ps, pe, &targets))
            };
            let want = score(&m);
            let needed = needed_frames(m.fps, hold, ps, pe);
            let mut scrambled = m.clone();
            for t in (0..m.frames).filter(|t| !needed.contains(t)) {
                let row = t * m.joints * 3;
                for v in &mut scrambled.data[row..row + m.joints * 3] {
                    *v = rng.random_range(-3.0f32..3.0);
                }
            }
            assert_eq!(score(&scrambled), want, "case {case}: {needed:?}");
        }
    }
}
