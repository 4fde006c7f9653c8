//! Joint layouts of the motion arrays: SMPL-X (55 joints) and SMPL / HumanML3D (22 joints).
//!
//! The first 22 SMPL-X joints are SMPL's, so the body joints have the same index in both
//! layouts; eyes and fingers exist only in SMPL-X. With 22 joints the head joint stands in for
//! the eye midpoint (an approximation docs/MODEL.md states).

use serde::{Deserialize, Serialize};

/// Joint indices shared by both layouts.
pub mod joint {
    pub const PELVIS: usize = 0;
    pub const HIP_L: usize = 1;
    pub const HIP_R: usize = 2;
    pub const SPINE1: usize = 3;
    pub const KNEE_L: usize = 4;
    pub const KNEE_R: usize = 5;
    pub const SPINE2: usize = 6;
    pub const ANKLE_L: usize = 7;
    pub const ANKLE_R: usize = 8;
    pub const SPINE3: usize = 9;
    pub const FOOT_L: usize = 10;
    pub const FOOT_R: usize = 11;
    pub const NECK: usize = 12;
    pub const COLLAR_L: usize = 13;
    pub const COLLAR_R: usize = 14;
    pub const HEAD: usize = 15;
    pub const SHOULDER_L: usize = 16;
    pub const SHOULDER_R: usize = 17;
    pub const ELBOW_L: usize = 18;
    pub const ELBOW_R: usize = 19;
    pub const WRIST_L: usize = 20;
    pub const WRIST_R: usize = 21;
    /// SMPL-X only.
    pub const JAW: usize = 22;
    /// SMPL-X only.
    pub const EYE_L: usize = 23;
    /// SMPL-X only.
    pub const EYE_R: usize = 24;
    /// SMPL-X only: first of the 15 left-hand joints (index 25-27, middle 28-30, pinky 31-33,
    /// ring 34-36, thumb 37-39).
    pub const LEFT_HAND_FIRST: usize = 25;
    /// SMPL-X only: first of the 15 right-hand joints, in the same order as the left.
    pub const RIGHT_HAND_FIRST: usize = 40;
}

/// Which skeleton a motion array uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum JointLayout {
    /// SMPL-X body, 55 joints (MM-Conv's own release).
    #[serde(rename = "smplx55")]
    SmplX55,
    /// SMPL / HumanML3D body, 22 joints.
    #[serde(rename = "smpl22")]
    Smpl22,
}

impl JointLayout {
    /// Number of joints per frame.
    pub fn joints(self) -> usize {
        match self {
            JointLayout::SmplX55 => 55,
            JointLayout::Smpl22 => 22,
        }
    }

    /// Whether the layout has eye joints (else the head joint stands in for the eye midpoint).
    pub fn has_eyes(self) -> bool {
        matches!(self, JointLayout::SmplX55)
    }

    pub fn name(self) -> &'static str {
        match self {
            JointLayout::SmplX55 => "smplx55",
            JointLayout::Smpl22 => "smpl22",
        }
    }
}
