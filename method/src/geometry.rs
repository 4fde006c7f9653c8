//! Small geometry helpers on nalgebra vectors, and the Unity-to-project frame conversion.

use nalgebra::Vector3;

pub type Vec3 = Vector3<f32>;

/// The project's world frame is right-handed with y up (SMPL-X's). AI2-THOR scenes are in
/// Unity's left-handed frame with y up: the same point has its z negated.
pub fn unity_to_project(p: [f64; 3]) -> [f64; 3] {
    [p[0], p[1], -p[2]]
}

/// The inverse of [`unity_to_project`] (the same flip).
pub fn project_to_unity(p: [f64; 3]) -> [f64; 3] {
    unity_to_project(p)
}

/// Angle in radians between two vectors; `None` when either has (near) zero length, so a
/// caller decides what a missing direction means instead of getting NaN.
pub fn angle_between(a: &Vec3, b: &Vec3) -> Option<f32> {
    let na = a.norm();
    let nb = b.norm();
    if na < 1e-9 || nb < 1e-9 {
        return None;
    }
    let c = (a.dot(b) / (na * nb)).clamp(-1.0, 1.0);
    Some(c.acos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unity_flip_negates_z_only_and_is_an_involution() {
        assert_eq!(unity_to_project([1.0, 2.0, 3.0]), [1.0, 2.0, -3.0]);
        assert_eq!(
            project_to_unity(unity_to_project([1.5, -2.0, 0.25])),
            [1.5, -2.0, 0.25]
        );
    }

    #[test]
    fn angle_of_zero_vector_is_none() {
        assert_eq!(angle_between(&Vec3::zeros(), &Vec3::x()), None);
        let a = angle_between(&Vec3::x(), &Vec3::y()).unwrap_or(f32::NAN);
        assert!((a - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
    }
}
