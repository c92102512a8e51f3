//! The state estimator of the flight controller and of the pilot: a
//! complementary filter for position and attitude ([`Complementary`]),
//! stepped on time-stamped measurements ([`Filter`]).
//!
//! Velocity and body rates (smooth, from the IMU side) are integrated; the
//! noisy position and attitude measurements pull the estimate back with a
//! weight of dt/τ per correction, so white measurement noise is averaged
//! over about τ while a bias-free estimate tracks the truth. τ = 0.2 s
//! costs ≈ 0.2 s of lag on the *noise-carrying* states only; velocity and
//! rates, which the MPC's damping acts on, pass through undelayed.
//!
//! One copy for both sides of the link: the SITL's FC runs it at every
//! physics step on its sensors and reports the estimate, as a real
//! autopilot reports its EKF's; `morphlink sim`'s pilot runs it on the
//! plant's measurements, and the service's on the FC's messages
//! (`morphlink::control::estimator`).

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

/// The running filter and what its next step integrates from.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    f: Complementary,
    /// Time of the last step and of the last fix used.
    t: f64,
    pos_t: f64,
    /// Velocity and body rates of the last step: a step integrates the
    /// mean of these and the new ones (trapezoid). The end value alone
    /// is off by a·dt²/2 per step under acceleration, and the correction
    /// (weight dt/τ) leaves a bias of a·dt·τ/2: 1.6 mm at 4 m/s² with
    /// the service's 4 ms step, where the mean is exact.
    vel: Vector3<f64>,
    body_rate: Vector3<f64>,
}

impl Filter {
    /// A filter with time constant `tau` (s, > 0) started at `m` (its
    /// position fix extrapolated to `m.t` with its velocity).
    pub fn start(m: &Measurement, tau: f64) -> Self {
        Self {
            f: Complementary::new(fix_at(m), m.attitude, tau),
            t: m.t,
            pos_t: m.pos_t,
            vel: m.vel,
            body_rate: m.body_rate,
        }
    }

    pub fn set_time_constant(&mut self, tau: f64) {
        self.f.set_time_constant(tau);
    }

    pub fn position(&self) -> Vector3<f64> {
        self.f.pos
    }

    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.f.attitude
    }

    /// Advance to `m`: integrate the velocity and body rates since the last
    /// step, pull toward the measured attitude and, when a new fix came,
    /// toward it (extrapolated to `m.t` with its velocity). A repeat of the
    /// last step's time (a lockstep SITL sending its state again) brings
    /// nothing new to integrate. Returns false, leaving the filter as it
    /// was, when `m` cannot be stepped on: a gap longer than `MAX_GAP_S`,
    /// time running backwards (an FC reboot) or non-finite input; the
    /// caller starts afresh there.
    pub fn step(&mut self, m: &Measurement) -> bool {
        let usable = m.attitude.coords.iter().all(|v| v.is_finite())
            && [m.pos, m.vel, m.body_rate]
                .iter()
                .flatten()
                .all(|v| v.is_finite());
        let dt = m.t - self.t;
        if !(usable && (0.0..=MAX_GAP_S + 1e-9).contains(&dt)) {
            return false;
        }
        if dt > 0.0 {
            self.f.predict(
                &((self.vel + m.vel) / 2.0),
                &((self.body_rate + m.body_rate) / 2.0),
                dt,
            );
            self.f.correct_attitude(&m.attitude, dt);
        }
        if m.pos_t > self.pos_t {
            self.f.correct_position(&fix_at(m), m.pos_t - self.pos_t);
            self.pos_t = m.pos_t;
        }
        (self.t, self.vel, self.body_rate) = (m.t, m.vel, m.body_rate);
        true
    }
}

/// The position fix of `m` extrapolated with its velocity to `m.t`.
fn fix_at(m: &Measurement) -> Vector3<f64> {
    m.pos + m.vel * (m.t - m.pos_t)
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

    fn sample(t: f64, pos: Vector3<f64>, vel: Vector3<f64>) -> Measurement {
        Measurement {
            t,
            attitude: UnitQuaternion::identity(),
            body_rate: Vector3::zeros(),
            pos,
            vel,
            pos_t: t,
            arm: 0.18,
            arm_rate: 0.0,
        }
    }

    #[test]
    fn a_constant_acceleration_is_integrated_without_a_bias() {
        // 4 m/s² (the paper plan's largest), exact measurements every 4 ms
        // (the service's step): the estimate is the truth. Integrating the
        // step's end velocity alone left a·dt·τ/2 = 1.6 mm behind.
        let a = Vector3::new(4.0, -2.0, 1.0);
        let truth = |t: f64| (a * t * t / 2.0, a * t);
        let (p0, v0) = truth(0.0);
        let mut f = Filter::start(&sample(0.0, p0, v0), 0.2);
        for k in 1..=500 {
            let t = k as f64 * 0.004;
            let (p, v) = truth(t);
            assert!(f.step(&sample(t, p, v)));
            assert!(
                (f.position() - p).norm() < 1e-9,
                "{k}: {}",
                (f.position() - p).norm()
            );
        }
    }

    #[test]
    fn a_repeated_time_changes_nothing_and_a_gap_or_a_reboot_is_refused() {
        let at = Vector3::new(1.0, 2.0, -3.0);
        let mut f = Filter::start(&sample(1.0, at, Vector3::zeros()), 0.2);
        assert!(f.step(&sample(1.004, at + Vector3::repeat(0.01), Vector3::zeros())));
        let (pos, att) = (f.position(), f.attitude());
        // The same instant again, with another (noisy) reading: kept as is.
        let mut again = sample(1.004, at - Vector3::repeat(0.01), Vector3::zeros());
        again.attitude = UnitQuaternion::from_euler_angles(0.01, 0.0, 0.0);
        again.pos_t = 1.004;
        assert!(f.step(&again));
        assert_eq!((f.position(), f.attitude()), (pos, att));
        // Beyond MAX_GAP_S, or time running backwards: not stepped.
        assert!(!f.step(&sample(1.2, at, Vector3::zeros())));
        assert!(!f.step(&sample(0.5, at, Vector3::zeros())));
        assert_eq!(f.position(), pos);
    }
}
