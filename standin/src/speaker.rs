//! The speaker's body: a planned sequence of references becomes continuous SMPL-X joint
//! positions (55 joints) at the recording's frame rate.
//!
//! The skeleton has SMPL-like proportions. The pelvis carries the legs (which do not walk:
//! the method reads arms, head and hips only), the torso twists toward what is pointed at, the
//! head turns to the target or the listener, and each arm blends between rest, a beat and a
//! pointing posture whose forearm ray misses the target by the planned error.

use std::f32::consts::PI;

use super::config::SynthConfig;
use poserefer_method::dataset::Motion;
use poserefer_method::dataset::truth::{GestureKind, PointStyle};
use poserefer_method::geometry::Vec3;
use poserefer_method::skeleton::joint;

/// Which arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// +1 for left (the body's left is +x when facing +z), -1 for right.
    fn sign(self) -> f32 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// One arm's part in a gesture.
#[derive(Debug, Clone)]
pub struct ArmPlan {
    pub side: Side,
    pub style: PointStyle,
    /// How far the arm goes from rest toward the full point (1 for a full point; less for a
    /// reduced one).
    pub extent: f32,
    /// Ray error added to the aim, radians (yaw about the vertical, pitch up).
    pub error_yaw: f32,
    pub error_pitch: f32,
}

/// A gesture's timing (seconds) and its arms.
#[derive(Debug, Clone)]
pub struct GesturePlan {
    pub kind: GestureKind,
    pub arms: Vec<ArmPlan>,
    pub prep: f64,
    pub hold_start: f64,
    pub hold_end: f64,
    pub end: f64,
}

/// A head turn to the target.
#[derive(Debug, Clone)]
pub struct GazePlan {
    pub on: f64,
    pub off: f64,
    pub error_yaw: f32,
    pub error_pitch: f32,
}

/// One reference as the body performs it.
#[derive(Debug, Clone)]
pub struct EventPlan {
    pub target: Vec3,
    pub gesture: GesturePlan,
    pub gaze: Option<GazePlan>,
    /// Time span the event can move the body in, seconds.
    pub start: f64,
    pub end: f64,
}

/// Where the speaker stands from a time on: a walk from the previous spot ends at `arrive`.
#[derive(Debug, Clone)]
pub struct PathPoint {
    pub depart: f64,
    pub arrive: f64,
    pub position: Vec3,
    /// The listener's head while the speaker stands here.
    pub listener: Vec3,
    /// Facing error around the listener direction, radians.
    pub facing_noise: f32,
}

/// Everything a recording's motion is made from.
#[derive(Debug, Clone)]
pub struct RecordingPlan {
    pub fps: f64,
    pub frames: usize,
    pub path: Vec<PathPoint>,
    pub events: Vec<EventPlan>,
    pub sway_phase: [f32; 3],
    pub tremor_phase: [f32; 2],
}

fn forward(yaw: f32) -> Vec3 {
    Vec3::new(yaw.sin(), 0.0, yaw.cos())
}

fn left(yaw: f32) -> Vec3 {
    Vec3::new(yaw.cos(), 0.0, -yaw.sin())
}

fn yaw_of(v: &Vec3) -> f32 {
    v.x.atan2(v.z)
}

fn wrap(a: f32) -> f32 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// 0 before `a`, rising to 1 at `b`, 1 until `c`, falling to 0 at `d`.
fn envelope(t: f64, a: f64, b: f64, c: f64, d: f64) -> f64 {
    if t <= a || t >= d {
        0.0
    } else if t < b {
        smoothstep((t - a) / (b - a).max(1e-6))
    } else if t <= c {
        1.0
    } else {
        1.0 - smoothstep((t - c) / (d - c).max(1e-6))
    }
}

/// Adds yaw and pitch (radians) to a direction.
pub fn rotate_yaw_pitch(d: &Vec3, yaw: f32, pitch: f32) -> Vec3 {
    let n = d.normalize();
    let y = yaw_of(&n) + yaw;
    let p = (n.y.clamp(-1.0, 1.0).asin() + pitch).clamp(-1.5, 1.5);
    Vec3::new(y.sin() * p.cos(), p.sin(), y.cos() * p.cos())
}

fn lerp_dir(a: &Vec3, b: &Vec3, w: f32) -> Vec3 {
    let v = a * (1.0 - w) + b * w;
    if v.norm() < 1e-6 { *b } else { v.normalize() }
}

/// Rotates `from` toward `to` by at most... fully at `w = 1` (normalised lerp, adequate for the
/// angles a head turns through).
fn turn(from: &Vec3, to: &Vec3, w: f32) -> Vec3 {
    lerp_dir(from, to, w)
}

/// The speaker's body proportions.
#[derive(Debug, Clone, Copy)]
pub struct Body {
    pub pelvis_height: f32,
    pub upper_arm: f32,
    pub forearm: f32,
}

/// Offsets from the pelvis in (left, up, forward), metres: SMPL-like neutral proportions.
const PELVIS_FRAME: [(usize, [f32; 3]); 9] = [
    (joint::HIP_L, [0.07, -0.09, 0.0]),
    (joint::HIP_R, [-0.07, -0.09, 0.0]),
    (joint::KNEE_L, [0.09, -0.48, 0.02]),
    (joint::KNEE_R, [-0.09, -0.48, 0.02]),
    (joint::ANKLE_L, [0.09, -0.87, -0.02]),
    (joint::ANKLE_R, [-0.09, -0.87, -0.02]),
    (joint::FOOT_L, [0.10, -0.92, 0.10]),
    (joint::FOOT_R, [-0.10, -0.92, 0.10]),
    (joint::SPINE1, [0.0, 0.10, -0.01]),
];
const TORSO_FRAME: [(usize, [f32; 3]); 8] = [
    (joint::SPINE2, [0.0, 0.24, 0.0]),
    (joint::SPINE3, [0.0, 0.30, 0.01]),
    (joint::NECK, [0.0, 0.51, -0.01]),
    (joint::COLLAR_L, [0.07, 0.42, 0.0]),
    (joint::COLLAR_R, [-0.07, 0.42, 0.0]),
    (joint::SHOULDER_L, [0.17, 0.43, -0.01]),
    (joint::SHOULDER_R, [-0.17, 0.43, -0.01]),
    (joint::HEAD, [0.0, 0.60, 0.02]),
];

fn offset(o: [f32; 3], yaw: f32) -> Vec3 {
    left(yaw) * o[0] + Vec3::y() * o[1] + forward(yaw) * o[2]
}

/// An arm's posture: upper-arm and forearm directions.
struct ArmPose {
    upper: Vec3,
    fore: Vec3,
    index_extended: bool,
}

/// Aims a forearm so that its ray from the wrist goes to `target`, then adds the error.
fn aim(
    shoulder: Vec3,
    target: Vec3,
    body: &Body,
    casual: bool,
    err: (f32, f32),
    torso_yaw: f32,
    side: Side,
) -> ArmPose {
    let up = Vec3::y();
    let out = left(torso_yaw) * side.sign();
    let mut fore = (target - shoulder).normalize();
    let upper_of = |fore: &Vec3| {
        if casual {
            // Hip-fire: the elbow stays low by the body, the forearm does the aiming.
            lerp_dir(&(-up + out * 0.15), &Vec3::new(fore.x, 0.0, fore.z), 0.35)
        } else {
            // Outstretched: the upper arm droops a little below the forearm line.
            lerp_dir(fore, &(-up), 0.12)
        }
    };
    for _ in 0..3 {
        let elbow = shoulder + upper_of(&fore) * body.upper_arm;
        let wrist = elbow + fore * body.forearm;
        let to = target - wrist;
        if to.norm() > 1e-3 {
            fore = to.normalize();
        }
    }
    let fore = rotate_yaw_pitch(&fore, err.0, err.1);
    ArmPose {
        upper: upper_of(&fore),
        fore,
        index_extended: true,
    }
}

fn rest(torso_yaw: f32, side: Side) -> ArmPose {
    let up = Vec3::y();
    let out = left(torso_yaw) * side.sign();
    let f = forward(torso_yaw);
    ArmPose {
        upper: (-up + out * 0.10 + f * 0.04).normalize(),
        fore: (-up + f * 0.35 + out * 0.05).normalize(),
        index_extended: false,
    }
}

fn beat(torso_yaw: f32, side: Side, t: f64) -> ArmPose {
    let up = Vec3::y();
    let out = left(torso_yaw) * side.sign();
    let f = forward(torso_yaw);
    let wobble = 0.14 * (2.0 * std::f64::consts::PI * 2.5 * t).sin() as f32;
    ArmPose {
        upper: (-up + f * 0.25 + out * 0.05).normalize(),
        fore: (f * 0.9 + up * (0.15 + wobble) - out * 0.3).normalize(),
        index_extended: false,
    }
}

fn blend(a: &ArmPose, b: &ArmPose, w: f32) -> ArmPose {
    ArmPose {
        upper: lerp_dir(&a.upper, &b.upper, w),
        fore: lerp_dir(&a.fore, &b.fore, w),
        index_extended: w > 0.5 && b.index_extended,
    }
}

/// Writes an arm and its hand into a frame.
fn write_arm(frame: &mut [Vec3; 55], side: Side, pose: &ArmPose, body: &Body, torso_yaw: f32) {
    let (sh, el, wr, hand) = match side {
        Side::Left => (
            joint::SHOULDER_L,
            joint::ELBOW_L,
            joint::WRIST_L,
            joint::LEFT_HAND_FIRST,
        ),
        Side::Right => (
            joint::SHOULDER_R,
            joint::ELBOW_R,
            joint::WRIST_R,
            joint::RIGHT_HAND_FIRST,
        ),
    };
    let elbow = frame[sh] + pose.upper * body.upper_arm;
    let wrist = elbow + pose.fore * body.forearm;
    frame[el] = elbow;
    frame[wr] = wrist;
    let d = pose.fore;
    let mut lateral = d.cross(&Vec3::y());
    if lateral.norm() < 1e-3 {
        lateral = left(torso_yaw);
    }
    let lateral = lateral.normalize() * side.sign();
    let palm = lateral.cross(&d).normalize() * side.sign();
    // SMPL-X hand order: index, middle, pinky, ring, thumb; three joints each.
    let fingers: [(f32, bool); 5] = [
        (0.022, true),
        (0.0, false),
        (-0.036, false),
        (-0.018, false),
        (0.035, false),
    ];
    for (fi, (lat, is_index)) in fingers.iter().enumerate() {
        let base = wrist + d * if fi == 4 { 0.03 } else { 0.085 } + lateral * *lat;
        let extended = *is_index && pose.index_extended;
        for k in 0..3 {
            let s = (k + 1) as f32;
            let p = if extended {
                base + d * (0.03 * s)
            } else {
                base + d * (0.012 * s) - palm * (0.012 * s)
            };
            frame[hand + fi * 3 + k] = p;
        }
    }
}

/// Synthesises the motion of a planned recording.
pub fn synthesize(plan: &RecordingPlan, cfg: &SynthConfig) -> Motion {
    let body = Body {
        pelvis_height: cfg.speaker.pelvis_height_m as f32,
        upper_arm: cfg.speaker.upper_arm_m as f32,
        forearm: cfg.speaker.forearm_m as f32,
    };
    let sway = cfg.speaker.sway_m as f32;
    let sway_hz = cfg.speaker.sway_hz;
    let tremor = (cfg.gesture.tremor_deg as f32).to_radians();
    let max_head_yaw = (cfg.gaze.max_head_yaw_deg as f32).to_radians();
    let mut data = Vec::with_capacity(plan.frames * 55 * 3);
    let mut path_i = 0usize;
    let mut event_i = 0usize;
    let tau = 2.0 * std::f64::consts::PI;
    for f in 0..plan.frames {
        let t = f as f64 / plan.fps;
        while path_i + 1 < plan.path.len() && plan.path[path_i + 1].depart <= t {
            path_i += 1;
        }
        let here = &plan.path[path_i];
        let root = match plan.path.get(path_i + 1) {
            Some(next) if t >= next.depart => here.position,
            _ if path_i > 0 && t < here.arrive => {
                let prev = &plan.path[path_i - 1];
                let w =
                    smoothstep((t - here.depart) / (here.arrive - here.depart).max(1e-6)) as f32;
                prev.position * (1.0 - w) + here.position * w
            }
            _ => here.position,
        };
        let sway_v = Vec3::new(
            sway * (tau * sway_hz * t + f64::from(plan.sway_phase[0])).sin() as f32,
            0.3 * sway * (tau * 2.0 * sway_hz * t + f64::from(plan.sway_phase[1])).sin() as f32,
            sway * (tau * 0.7 * sway_hz * t + f64::from(plan.sway_phase[2])).sin() as f32,
        );
        let pelvis = root + Vec3::new(0.0, body.pelvis_height, 0.0) + sway_v;
        let to_listener = here.listener - pelvis;
        let base_yaw =
            yaw_of(&to_listener) + here.facing_noise + 0.03 * (tau * 0.1 * t).sin() as f32;

        while event_i + 1 < plan.events.len() && plan.events[event_i].end < t {
            event_i += 1;
        }
        let event = plan
            .events
            .get(event_i)
            .filter(|e| t >= e.start && t <= e.end);

        let (mut pelvis_yaw, mut torso_yaw) = (base_yaw, base_yaw);
        let mut arm_weight = [0.0f32; 2];
        let mut gaze_weight = 0.0f32;
        if let Some(e) = event {
            let g = &e.gesture;
            let w = envelope(t, g.prep, g.hold_start, g.hold_end, g.end) as f32;
            for a in &g.arms {
                arm_weight[(a.side == Side::Right) as usize] = w;
            }
            if g.kind == GestureKind::Point {
                let delta =
                    wrap(yaw_of(&(e.target - pelvis)) - base_yaw).clamp(-PI * 0.75, PI * 0.75);
                pelvis_yaw += cfg.gaze.pelvis_follow as f32 * delta * w;
                torso_yaw += cfg.gaze.torso_follow as f32 * delta * w;
            }
            if let Some(gz) = &e.gaze {
                gaze_weight = envelope(t, gz.on - 0.25, gz.on, gz.off, gz.off + 0.25) as f32;
            }
        }

        let mut frame = [Vec3::zeros(); 55];
        frame[joint::PELVIS] = pelvis;
        for (j, o) in PELVIS_FRAME {
            frame[j] = pelvis + offset(o, pelvis_yaw);
        }
        // The head's wanted direction; a turn past the neck's range turns the torso too.
        let head_base = pelvis + offset([0.0, 0.60, 0.02], torso_yaw);
        let eye_guess = head_base + Vec3::new(0.0, 0.04, 0.0) + forward(torso_yaw) * 0.09;
        let to_listener_eye = (here.listener - eye_guess).normalize();
        let mut head_dir = to_listener_eye;
        if let Some(e) = event
            && let Some(gz) = &e.gaze
        {
            let to_target = rotate_yaw_pitch(&(e.target - eye_guess), gz.error_yaw, gz.error_pitch);
            head_dir = turn(&to_listener_eye, &to_target, gaze_weight);
        }
        let rel = wrap(yaw_of(&head_dir) - torso_yaw);
        if rel.abs() > max_head_yaw {
            torso_yaw += rel - rel.signum() * max_head_yaw;
        }
        for (j, o) in TORSO_FRAME {
            frame[j] = pelvis + offset(o, torso_yaw);
        }
        let head = frame[joint::HEAD];
        let h = head_dir;
        let up_h = {
            let u = Vec3::y() - h * h.y;
            if u.norm() < 1e-3 {
                -forward(torso_yaw)
            } else {
                u.normalize()
            }
        };
        let l_h = up_h.cross(&h);
        frame[joint::JAW] = head - up_h * 0.04 + h * 0.07;
        frame[joint::EYE_L] = head + up_h * 0.04 + h * 0.085 + l_h * 0.032;
        frame[joint::EYE_R] = head + up_h * 0.04 + h * 0.085 - l_h * 0.032;

        for side in [Side::Left, Side::Right] {
            let si = (side == Side::Right) as usize;
            let shoulder = frame[if side == Side::Left {
                joint::SHOULDER_L
            } else {
                joint::SHOULDER_R
            }];
            let rest_pose = rest(torso_yaw, side);
            let pose = match event {
                Some(e) if arm_weight[si] > 0.0 => {
                    let g = &e.gesture;
                    let w = arm_weight[si];
                    match (g.kind, g.arms.iter().find(|a| a.side == side)) {
                        (GestureKind::Point, Some(a)) => {
                            let in_hold = t >= g.hold_start && t <= g.hold_end;
                            let jitter = if in_hold {
                                (
                                    tremor
                                        * (tau * 9.0 * t + f64::from(plan.tremor_phase[0])).sin()
                                            as f32,
                                    tremor
                                        * (tau * 11.0 * t + f64::from(plan.tremor_phase[1])).sin()
                                            as f32,
                                )
                            } else {
                                (0.0, 0.0)
                            };
                            let casual = a.style == PointStyle::Casual;
                            let point = aim(
                                shoulder,
                                e.target,
                                &body,
                                casual,
                                (a.error_yaw + jitter.0, a.error_pitch + jitter.1),
                                torso_yaw,
                                side,
                            );
                            blend(&rest_pose, &point, w * a.extent)
                        }
                        (GestureKind::Beat, Some(_)) => {
                            blend(&rest_pose, &beat(torso_yaw, side, t), w)
                        }
                        _ => rest_pose,
                    }
                }
                _ => rest_pose,
            };
            write_arm(&mut frame, side, &pose, &body, torso_yaw);
        }
        for p in &frame {
            data.extend_from_slice(&[p.x, p.y, p.z]);
        }
    }
    Motion {
        fps: plan.fps,
        joints: 55,
        frames: plan.frames,
        first: 0,
        data: data.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_pitch_rotation_is_exact_for_small_angles() {
        let d = Vec3::new(0.0, 0.0, 1.0);
        let r = rotate_yaw_pitch(&d, 0.1, 0.0);
        let angle = poserefer_method::geometry::angle_between(&d, &r).unwrap_or(f32::NAN);
        assert!((angle - 0.1).abs() < 1e-5, "{angle}");
    }

    #[test]
    fn envelope_shape() {
        assert_eq!(envelope(0.0, 1.0, 2.0, 3.0, 4.0), 0.0);
        assert_eq!(envelope(2.5, 1.0, 2.0, 3.0, 4.0), 1.0);
        assert!((envelope(1.5, 1.0, 2.0, 3.0, 4.0) - 0.5).abs() < 1e-12);
        assert_eq!(envelope(4.5, 1.0, 2.0, 3.0, 4.0), 0.0);
    }

    #[test]
    fn deliberate_aim_without_error_points_the_forearm_at_the_target() {
        let body = Body {
            pelvis_height: 0.93,
            upper_arm: 0.27,
            forearm: 0.25,
        };
        let shoulder = Vec3::new(-0.17, 1.36, 0.0);
        let target = Vec3::new(1.0, 0.8, 3.0);
        let pose = aim(shoulder, target, &body, false, (0.0, 0.0), 0.0, Side::Right);
        let wrist = shoulder + pose.upper * body.upper_arm + pose.fore * body.forearm;
        let angle = poserefer_method::geometry::angle_between(&pose.fore, &(target - wrist))
            .unwrap_or(f32::NAN);
        assert!(angle.to_degrees() < 0.5, "{}", angle.to_degrees());
    }

    #[test]
    fn a_reduced_point_reaches_out_less_the_smaller_its_extent() {
        let body = Body {
            pelvis_height: 0.93,
            upper_arm: 0.27,
            forearm: 0.25,
        };
        let shoulder = Vec3::new(-0.17, 1.36, 0.0);
        let target = Vec3::new(-0.5, 1.0, 3.0);
        let point = aim(shoulder, target, &body, false, (0.0, 0.0), 0.0, Side::Right);
        let rest_pose = rest(0.0, Side::Right);
        let reach = |extent: f32| {
            let p = blend(&rest_pose, &point, extent);
            let wrist = shoulder + p.upper * body.upper_arm + p.fore * body.forearm;
            (wrist - shoulder).z
        };
        let (low, mid, full) = (reach(0.2), reach(0.5), reach(1.0));
        assert!(low < mid && mid < full, "{low} {mid} {full}");
        assert!(full > 0.4 && low < 0.3, "{low} {full}");
    }
}
