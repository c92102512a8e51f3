//! Frame conventions: local NED world, FRD body, ZYX (yaw-pitch-roll) Euler
//! angles as MAVLink's ATTITUDE uses them.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Unit vector "down" in NED.
pub fn down() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, 1.0)
}

/// Rotation body → world from ZYX Euler angles.
pub fn rotation_from_euler(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    Rotation3::from_euler_angles(roll, pitch, yaw).into_inner()
}

/// ZYX Euler angles `(roll, pitch, yaw)` of a body → world rotation.
pub fn euler_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let pitch = -r[(2, 0)].clamp(-1.0, 1.0).asin();
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    (roll, pitch, yaw)
}

/// Quaternion (w, x, y, z), NED → body as MAVLink writes it, of a rotation.
pub fn quaternion_from_rotation(r: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r))
}

/// Tilt of the body z axis from the vertical, rad.
pub fn tilt(r: &Matrix3<f64>) -> f64 {
    r[(2, 2)].clamp(-1.0, 1.0).acos()
}

/// Wrap an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip_and_conventions() {
        let (r, p, y) = (0.3, -0.2, 1.1);
        let m = rotation_from_euler(r, p, y);
        let (r2, p2, y2) = euler_from_rotation(&m);
        assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        // Positive pitch tips the nose up: body x gains a negative down component.
        let m = rotation_from_euler(0.0, 0.1, 0.0);
        assert!(m[(2, 0)] < 0.0);
        // Positive roll drops the right side: body y points partly down.
        let m = rotation_from_euler(0.1, 0.0, 0.0);
        assert!(m[(2, 1)] > 0.0);
        assert!((tilt(&rotation_from_euler(0.2, 0.0, 0.7)) - 0.2).abs() < 1e-12);
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}
