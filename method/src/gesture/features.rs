//! The 16 kinematic features of the gesture classifier: 8 per arm, over the phrase window
//! widened by 0.5 s on each side.
//!
//! Per arm: maximum and mean extension (wrist-shoulder distance over arm length), maximum wrist
//! elevation above the shoulder, maximum horizontal reach, maximum straightness (cosine between
//! upper arm and forearm), peak wrist speed, stillness (the slowest 5-frame mean wrist speed:
//! a pointing hold is still), and the share of frames reaching out more than half an arm.

use crate::dataset::Motion;
use crate::hold::{WINDOW_PAD_S, horizontal_reach};
use crate::skeleton::joint;

pub const FEATURES: usize = 16;

/// Names, in order (right arm first).
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "r_max_extension",
    "r_mean_extension",
    "r_max_elevation",
    "r_max_reach",
    "r_max_straightness",
    "r_peak_speed",
    "r_stillness",
    "r_reach_share",
    "l_max_extension",
    "l_mean_extension",
    "l_max_elevation",
    "l_max_reach",
    "l_max_straightness",
    "l_peak_speed",
    "l_stillness",
    "l_reach_share",
];

/// The frame range of a phrase window widened by [`WINDOW_PAD_S`], clipped to the recording.
pub fn window(
    motion: &Motion,
    phrase_start: f64,
    phrase_end: f64,
) -> std::ops::RangeInclusive<usize> {
    let last = motion.frames.saturating_sub(1);
    let f = |s: f64| ((s * motion.fps).round().max(0.0) as usize).min(last);
    f(phrase_start - WINDOW_PAD_S)..=f(phrase_end + WINDOW_PAD_S)
}

fn arm_features(
    motion: &Motion,
    frames: std::ops::RangeInclusive<usize>,
    s: usize,
    e: usize,
    w: usize,
) -> [f32; 8] {
    let mut max_ext = 0.0f32;
    let mut sum_ext = 0.0f32;
    let mut max_elev = f32::MIN;
    let mut max_reach = 0.0f32;
    let mut max_straight = -1.0f32;
    let mut reach_frames = 0usize;
    let mut speeds = Vec::new();
    let n = frames.clone().count().max(1);
    for t in frames.clone() {
        let (ps, pe, pw) = (motion.joint(t, s), motion.joint(t, e), motion.joint(t, w));
        let (upper, fore) = (pe - ps, pw - pe);
        let length = upper.norm() + fore.norm();
        if length > 1e-6 {
            let ext = (pw - ps).norm() / length;
            max_ext = max_ext.max(ext);
            sum_ext += ext;
            max_elev = max_elev.max((pw.y - ps.y) / length);
        }
        if upper.norm() > 1e-6 && fore.norm() > 1e-6 {
            max_straight = max_straight.max(upper.dot(&fore) / (upper.norm() * fore.norm()));
        }
        let reach = horizontal_reach(motion, t, s, e, w);
        max_reach = max_reach.max(reach);
        reach_frames += usize::from(reach > 0.5);
        if t > 0 {
            speeds.push((pw - motion.joint(t - 1, w)).norm() * motion.fps as f32);
        }
    }
    let peak_speed = speeds.iter().copied().fold(0.0f32, f32::max);
    let stillness = if speeds.len() >= 5 {
        speeds
            .windows(5)
            .map(|x| x.iter().sum::<f32>() / 5.0)
            .fold(f32::MAX, f32::min)
    } else {
        peak_speed
    };
    [
        max_ext,
        sum_ext / n as f32,
        if max_elev == f32::MIN { -1.0 } else { max_elev },
        max_reach,
        max_straight,
        peak_speed,
        stillness,
        reach_frames as f32 / n as f32,
    ]
}

/// The 16 features of one reference. Defined (finite) for any motion, even a single frame.
pub fn features(motion: &Motion, phrase_start: f64, phrase_end: f64) -> [f32; FEATURES] {
    let mut out = [0.0f32; FEATURES];
    if motion.frames == 0 {
        return out;
    }
    let frames = window(motion, phrase_start, phrase_end);
    out[..8].copy_from_slice(&arm_features(
        motion,
        frames.clone(),
        joint::SHOULDER_R,
        joint::ELBOW_R,
        joint::WRIST_R,
    ));
    out[8..].copy_from_slice(&arm_features(
        motion,
        frames,
        joint::SHOULDER_L,
        joint::ELBOW_L,
        joint::WRIST_L,
    ));
    out
}
