//! Complementary filter for position and attitude.
//!
//! Velocity and body rates (smooth, from the IMU side) are integrated; the
//! noisy position and attitude measurements pull the estimate back with a
//! weight of dt/τ per correction, so white measurement noise is averaged
//! over about τ while a bias-free estimate tracks the truth. τ = 0.2 s
//! costs ≈ 0.2 s of lag on the *noise-carrying* states only; velocity and
//! rates, which the MPC's damping acts on, pass through undelayed.

use nalgebra::{UnitQuaternion, Vector3};

/// Position and attitude estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Complementary {
    pub pos: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    time_constant: f64,
}

impl Complementary {
    /// Start at a measurement. `time_constant` (s) must be > 0; a
    /// non-positive or non-finite one makes every correction take the
    /// measurement as it is (no filtering).
    pub fn new(pos: Vector3<f64>, attitude: UnitQuaternion<f64>, time_constant: f64) -> Self {
        Self {
            pos,
            attitude,
            time_constant,
        }
    }

    fn weight(&self, dt: f64) -> f64 {
        if self.time_constant > 0.0 && self.time_constant.is_finite() {
            (dt / self.time_constant).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }

    /// Integrate velocity (world) and body rates over `dt`.
    pub fn predict(&mut self, vel: &Vector3<f64>, body_rate: &Vector3<f64>, dt: f64) {
        self.pos += vel * dt;
        self.attitude *= UnitQuaternion::from_scaled_axis(body_rate * dt);
    }

    /// Pull the position toward a measurement taken now; `dt` is the time
    /// since the previous position correction.
    pub fn correct_position(&mut self, measured: &Vector3<f64>, dt: f64) {
        let w = self.weight(dt);
        self.pos += (measured - self.pos) * w;
    }

    /// Pull the attitude toward a measurement taken now; `dt` is the time
    /// since the previous attitude correction.
    pub fn correct_attitude(&mut self, measured: &UnitQuaternion<f64>, dt: f64) {
        let w = self.weight(dt);
        self.attitude = self
            .attitude
            .try_slerp(measured, w, 1e-9)
            .unwrap_or(*measured);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_white_noise_and_keeps_a_constant_state() {
        // A vehicle at rest at (1, 2, −3) measured with ±0.01 alternating
        // noise: the estimate stays within a small fraction of it.
        let truth = Vector3::new(1.0, 2.0, -3.0);
        let mut f = Complementary::new(truth, UnitQuaternion::identity(), 0.2);
        let dt = 0.004;
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let n = if k % 2 == 0 { 0.01 } else { -0.01 };
            f.predict(&Vector3::zeros(), &Vector3::zeros(), dt);
            f.correct_position(&(truth + Vector3::repeat(n)), dt);
            f.correct_attitude(&UnitQuaternion::from_euler_angles(n, -n, 0.0), dt);
            worst = worst.max((f.pos - truth).amax());
        }
        assert!(worst < 0.0006, "{worst}");
        assert!(f.attitude.angle() < 0.001);
    }

    #[test]
    fn follows_motion_through_velocity_and_rates_without_lag() {
        // Constant velocity and yaw rate, exact measurements: the estimate
        // equals the truth at every step (prediction carries the motion).
        let v = Vector3::new(1.0, -0.5, 0.2);
        let w = Vector3::new(0.0, 0.0, 0.3);
        let dt = 0.004;
        let mut f = Complementary::new(Vector3::zeros(), UnitQuaternion::identity(), 0.2);
        for k in 1..=500 {
            let t = k as f64 * dt;
            f.predict(&v, &w, dt);
            f.correct_position(&(v * t), dt);
            f.correct_attitude(&UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3 * t), dt);
        }
        assert!((f.pos - v * 2.0).norm() < 1e-9);
        assert!((f.attitude.euler_angles().2 - 0.6).abs() < 1e-9);
    }

    #[test]
    fn no_time_constant_means_no_filtering() {
        let mut f = Complementary::new(Vector3::zeros(), UnitQuaternion::identity(), 0.0);
        let m = Vector3::new(0.3, 0.0, 0.0);
        f.correct_position(&m, 0.004);
        assert_eq!(f.pos, m);
    }
}
