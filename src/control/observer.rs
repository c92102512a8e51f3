//! Disturbance observer of the position loop (issue 10 item 3: offset-free
//! tracking).
//!
//! # Why
//! The velocity-form MPC's embedded integrator removes a constant error
//! only through the tracking error itself: a model error (mass, thrust
//! coefficient, drag, wind) first has to push the vehicle off the plan, and
//! every change of the plan's acceleration changes the error again (the
//! feed-forward thrust of a vehicle 15 % heavier than modelled is 15 % short
//! of whatever the plan asks). An observer sees the error as a force, from
//! the velocity, before it becomes a position error.
//!
//! # What
//! Per NED axis a Luenberger observer of the velocity error to the plan
//! and a constant acceleration disturbance `d`, on the position loop's own
//! model: `ė_v = R_ψ·(−g·s_θ, g·s_φ, −s_T/m) + d`, `ḋ = 0`, where `s` is
//! what is really flown relative to the plan: the estimated roll and pitch
//! minus the plan's, and the thrust commanded (after attitude priority or
//! any clamp, lagged like the motors) minus the plan's. A saturated thrust
//! is then not mistaken for a disturbance (that would wind the estimate
//! up), and a multiplicative error (a heavier vehicle) shows where it acts,
//! in the thrust: once the thrust is compensated, the plan's tilt gives the
//! plan's horizontal acceleration again. Gains `L₁ = 2ω`, `L₂ = ω²` place
//! both poles at `−ω`.
//!
//! The estimate goes into the position loop as feed-forward: the roll,
//! pitch and thrust that cancel it (`δθ = d_fwd/g`, `δφ = −d_right/g`,
//! `δT = m·d_down`, heading frame), added to the plan's before the bounds
//! are taken, so the MPC predicts with the disturbance cancelled and its
//! constraints hold on what is really flown.
//!
//! # Anti-windup
//! `d` is clamped to `max_accel` per axis (a crash, a vehicle held on the
//! ground or a burst cannot drive it without bound) and the observer is
//! re-seeded with the measured velocity whenever the controller restarts.

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Settings of the position disturbance observer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverConfig {
    /// Observer bandwidth ω, rad/s (both poles at −ω).
    pub bandwidth: f64,
    /// |dᵢ| bound per NED axis, m/s².
    pub max_accel: f64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            bandwidth: 3.0,
            max_accel: 3.0,
        }
    }
}

impl ObserverConfig {
    pub fn is_valid(&self) -> bool {
        self.bandwidth.is_finite()
            && self.bandwidth > 0.0
            && self.max_accel.is_finite()
            && self.max_accel >= 0.0
    }
}

/// The observer's state.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    cfg: ObserverConfig,
    mass: f64,
    gravity: f64,
    thrust_lag_s: f64,
    v_hat: Vector3<f64>,
    d_hat: Vector3<f64>,
    thrust: f64,
    started: bool,
}

impl DisturbanceObserver {
    /// For a vehicle of `mass` (the model's) under `gravity`, whose thrust
    /// follows its command with a `thrust_lag_s` first-order lag.
    pub fn new(cfg: ObserverConfig, mass: f64, gravity: f64, thrust_lag_s: f64) -> Self {
        Self {
            cfg,
            mass,
            gravity,
            thrust_lag_s,
            v_hat: Vector3::zeros(),
            d_hat: Vector3::zeros(),
            thrust: 0.0,
            started: false,
        }
    }

    /// The disturbance estimate, NED, m/s².
    pub fn estimate(&self) -> Vector3<f64> {
        self.d_hat
    }

    /// Advance by `dt` s: `vel_error` the measured velocity minus the
    /// plan's (NED); `flown` the roll and pitch flown minus the plan's and
    /// the thrust commanded minus the plan's (N), over the last `dt`;
    /// `yaw` the heading they are taken in.
    pub fn update(&mut self, dt: f64, vel_error: &Vector3<f64>, flown: [f64; 3], yaw: f64) {
        if !self.started {
            self.v_hat = *vel_error;
            self.thrust = flown[2];
            self.started = true;
            return;
        }
        let a = (-dt / self.thrust_lag_s).exp();
        self.thrust = a * self.thrust + (1.0 - a) * flown[2];
        let g = self.gravity;
        let heading = Vector3::new(-g * flown[1], g * flown[0], -self.thrust / self.mass);
        let model = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * heading;
        let w = self.cfg.bandwidth;
        let innov = vel_error - self.v_hat;
        // Semi-implicit Euler: d first, then v with the new d.
        let m = self.cfg.max_accel;
        self.d_hat = (self.d_hat + dt * w * w * innov).map(|x| x.clamp(-m, m));
        self.v_hat += dt * (model + self.d_hat + 2.0 * w * innov);
    }

    /// The roll, pitch and thrust corrections (heading frame of yaw `yaw`)
    /// that cancel the estimate: the position loop adds them to its
    /// feed-forward.
    pub fn compensation(&self, yaw: f64) -> [f64; 3] {
        let (s, c) = yaw.sin_cos();
        let d = self.d_hat;
        // World NED → heading (forward, right, down).
        let fwd = c * d.x + s * d.y;
        let right = -s * d.x + c * d.y;
        let g = self.gravity;
        [-right / g, fwd / g, self.mass * d.z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point mass 15 % heavier than modelled, hovering on the plan's
    /// thrust plus the observer's compensation: the estimate converges to
    /// the missing acceleration and the compensation to the missing thrust.
    #[test]
    fn a_heavier_vehicle_is_seen_as_a_downward_disturbance_and_cancelled() {
        let (m, g) = (1.6, 9.81);
        let mut obs = DisturbanceObserver::new(ObserverConfig::default(), m, g, 0.02);
        let (mut v, dt) = (Vector3::zeros(), 0.02);
        for _ in 0..500 {
            let extra = obs.compensation(0.0)[2];
            obs.update(dt, &v, [0.0, 0.0, extra], 0.0);
            // True plant: mass 1.15·m, thrust as commanded.
            v.z += dt * (g - (m * g + extra) / (1.15 * m));
        }
        // In the loop's model (nominal mass) the missing thrust is 0.15·m·g.
        let want = 0.15 * g;
        assert!(
            (obs.estimate().z - want).abs() < 0.02 * want,
            "{}",
            obs.estimate()
        );
        let c = obs.compensation(0.0);
        assert!((c[2] - 0.15 * m * g).abs() < 0.05, "{c:?}");
        // The vehicle no longer accelerates.
        let accel = g - (m * g + c[2]) / (1.15 * m);
        assert!(accel.abs() < 0.01, "{accel}");
    }

    #[test]
    fn a_sideways_push_maps_to_roll_in_the_heading_frame_and_is_bounded() {
        let cfg = ObserverConfig {
            bandwidth: 3.0,
            max_accel: 1.0,
        };
        let mut obs = DisturbanceObserver::new(cfg, 1.6, 9.81, 0.02);
        let mut v = Vector3::zeros();
        for _ in 0..1000 {
            obs.update(0.02, &v, [0.0; 3], 0.0);
            v.y += 0.02 * 5.0; // 5 m/s² east, uncancelled
        }
        // Clamped at the bound, not wound up.
        assert!((obs.estimate().y - 1.0).abs() < 1e-12);
        // Heading north: east is right, cancelled by rolling left.
        let c = obs.compensation(0.0);
        assert!(
            (c[0] + 1.0 / 9.81).abs() < 1e-9 && c[1].abs() < 1e-9,
            "{c:?}"
        );
        // Heading east: east is forward, cancelled by pitching up.
        let c = obs.compensation(std::f64::consts::FRAC_PI_2);
        assert!(
            (c[1] - 1.0 / 9.81).abs() < 1e-9 && c[0].abs() < 1e-9,
            "{c:?}"
        );
    }

    /// What the model explains is no disturbance: a roll flown off the plan
    /// accelerates the vehicle sideways exactly as predicted.
    #[test]
    fn a_tilt_the_model_predicts_leaves_the_estimate_at_zero() {
        let mut obs = DisturbanceObserver::new(ObserverConfig::default(), 1.6, 9.81, 0.02);
        let mut v = Vector3::zeros();
        let yaw = 0.7;
        for _ in 0..300 {
            obs.update(0.02, &v, [0.05, 0.0, 0.0], yaw);
            // Roll right in heading `yaw`: accelerate along its right axis.
            v += 0.02 * 9.81 * 0.05 * Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
        }
        assert!(obs.estimate().norm() < 0.05, "{}", obs.estimate());
    }
}
