//! The state estimator: a complementary filter for position and attitude
//! ([`Complementary`]), driven by time-stamped measurements
//! ([`StateEstimator`]), and the arm rate from arm-length samples.
//!
//! Velocity and body rates (smooth, from the IMU side) are integrated; the
//! noisy position and attitude measurements pull the estimate back with a
//! weight of dt/τ per correction, so white measurement noise is averaged
//! over about τ while a bias-free estimate tracks the truth. τ = 0.2 s
//! costs ≈ 0.2 s of lag on the *noise-carrying* states only; velocity and
//! rates, which the MPC's damping acts on, pass through undelayed.

use nalgebra::{UnitQuaternion, Vector3};

use super::Estimate;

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

    pub fn set_time_constant(&mut self, time_constant: f64) {
        self.time_constant = time_constant;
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

/// What the vehicle reports at one instant, as the estimator takes it.
/// Times are seconds on the vehicle's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Time of the attitude and body rates.
    pub t: f64,
    pub attitude: UnitQuaternion<f64>,
    pub body_rate: Vector3<f64>,
    /// The latest position fix, its velocity and its own time (a flight
    /// controller sends position less often than attitude).
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub pos_t: f64,
    /// Arm length (m) and its rate (m/s).
    pub arm: f64,
    pub arm_rate: f64,
}

/// Longest gap (s) the filter integrates across; a longer one restarts it
/// at the measurement.
const MAX_GAP_S: f64 = 0.1;

/// The complementary filter driven by time-stamped measurements: the one
/// estimator of `morphlink sim` (every plant step) and of the service
/// (every FC ATTITUDE).
#[derive(Debug, Clone, PartialEq)]
pub struct StateEstimator {
    /// `None`: no filtering, the measurements are the estimate.
    time_constant: Option<f64>,
    /// The filter, the time of its last step and of the last fix used.
    filter: Option<(Complementary, f64, f64)>,
}

impl StateEstimator {
    pub fn new(time_constant: Option<f64>) -> Self {
        Self {
            time_constant,
            filter: None,
        }
    }

    /// Forget the state: the next measurement starts the filter afresh.
    pub fn reset(&mut self) {
        self.filter = None;
    }

    /// Take over `other`'s filter state (keeping this time constant).
    pub fn keep_state(&mut self, other: &StateEstimator) {
        self.filter = other.filter.clone();
        if let (Some(tau), Some((f, _, _))) = (self.time_constant, self.filter.as_mut()) {
            f.set_time_constant(tau);
        }
        if self.time_constant.is_none() {
            self.filter = None;
        }
    }

    /// The filtered position, once started.
    pub fn position(&self) -> Option<Vector3<f64>> {
        self.filter.as_ref().map(|(f, _, _)| f.pos)
    }

    /// Advance to `m`: integrate the velocity and body rates since the last
    /// step, pull toward the measured attitude and, when a new fix came,
    /// toward it (extrapolated to `m.t` with its velocity). A gap, time
    /// running backwards (an FC reboot) or non-finite input restarts the
    /// filter at the measurement. Returns the estimate at `m.t`.
    pub fn update(&mut self, m: &Measurement) -> Estimate {
        let (pos, attitude) = match self.time_constant {
            Some(tau) => self.filter_step(m, tau),
            None => (m.pos, m.attitude),
        };
        Estimate {
            t: m.t,
            pos,
            vel: m.vel,
            attitude,
            body_rate: m.body_rate,
            arm: m.arm,
            arm_rate: m.arm_rate,
        }
    }

    fn filter_step(&mut self, m: &Measurement, tau: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let fix = m.pos + m.vel * (m.t - m.pos_t);
        let usable = m.attitude.coords.iter().all(|v| v.is_finite())
            && [m.pos, m.vel, m.body_rate]
                .iter()
                .flatten()
                .all(|v| v.is_finite());
        match self.filter.as_mut() {
            Some((f, t0, tp0)) if usable && m.t > *t0 && m.t - *t0 <= MAX_GAP_S + 1e-9 => {
                let dt = m.t - *t0;
                f.predict(&m.vel, &m.body_rate, dt);
                f.correct_attitude(&m.attitude, dt);
                if m.pos_t > *tp0 {
                    f.correct_position(&fix, m.pos_t - *tp0);
                    *tp0 = m.pos_t;
                }
                *t0 = m.t;
            }
            _ => self.filter = Some((Complementary::new(fix, m.attitude, tau), m.t, m.pos_t)),
        }
        let (f, _, _) = self.filter.as_ref().expect("just set");
        (f.pos, f.attitude)
    }
}

/// An arm-length sample with the rate since the previous one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    /// Length, m.
    pub len: f64,
    /// Rate, m/s (finite difference of the samples).
    pub rate: f64,
    /// Time of the sample, ms on the FC's clock.
    pub t_ms: u32,
}

impl ArmSample {
    /// The sample `len` at `t_ms` after `prev`: the rate from the two (the
    /// previous rate if no time passed; 0 for the first).
    pub fn next(prev: Option<ArmSample>, len: f64, t_ms: u32) -> ArmSample {
        let rate = match prev {
            Some(p) if t_ms > p.t_ms => (len - p.len) / ((t_ms - p.t_ms) as f64 / 1000.0),
            Some(p) => p.rate,
            None => 0.0,
        };
        ArmSample { len, rate, t_ms }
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
