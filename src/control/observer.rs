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
//! # The model about the plan ([`ObserverModel::Plan`], Direct mode)
//! The small-angle model is hover's: far off a tilted plan (a 0.6 m
//! sideways burst at the corridor entrance, plan at 0.42 rad with the
//! thrust at its bound) its error (`δT·sin(tilt)/m`, `(T/m − g)·δθ`)
//! reached 1.1 m/s², the observer took it for a force, and unwinding it was a
//! ±0.015 m swing that kept that cell from settling within 3 s. The model
//! about the plan is the Jacobian `J` of the thrust vector at the plan's
//! roll, pitch and thrust (heading frame), and the compensation its
//! inverse, `c = −J⁻¹·d`. Alone, that regressed a mass error: the error of
//! a heavier vehicle is along the thrust axis, so as the plan's tilt turns
//! through the corridor its world components change faster than the
//! observer follows (mass −15 %, Attitude: 0.0238 m against 0.0042). So
//! `d` is held on a basis that turns with the plan, `d = B·δ`, `B = [fwd,
//! right, thrust axis]`: a thrust-proportional error is then a constant
//! `δ_T`, compensated by thrust alone (`J⁻¹` maps the thrust axis onto
//! δT), and a horizontal force stays horizontal. Small-angle
//! ([`ObserverModel::SmallAngle`]) is the same model at hover's plan.
//!
//! # Anti-windup
//! `d` is clamped to `max_accel` per axis (a crash, a vehicle held on the
//! ground or a burst cannot drive it without bound) and the observer is
//! re-seeded with the measured velocity whenever the controller restarts.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// The observer's model of what is flown off the plan (see the module
/// docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObserverModel {
    /// The position loop's model, about hover: `R_ψ·(−g·s_θ, g·s_φ,
    /// −s_T/m)`, `d` per NED axis.
    SmallAngle,
    /// The thrust vector's Jacobian at the plan's roll, pitch and thrust,
    /// `d` on the basis (fwd, right, the plan's thrust axis).
    Plan,
}

/// Settings of the position disturbance observer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverConfig {
    /// Observer bandwidth ω, rad/s (both poles at −ω).
    pub bandwidth: f64,
    /// |dᵢ| bound per axis (NED, or per basis vector with
    /// [`ObserverModel::Plan`]), m/s².
    pub max_accel: f64,
    /// `None`: by output mode, [`ObserverModel::Plan`] in Direct mode,
    /// [`ObserverModel::SmallAngle`] in Attitude mode (there the plan's
    /// model regressed the mass and thrust-coefficient errors of issue 10
    /// item 3 by 0.7–1.2 mm, the start-up transient, and no Attitude burst
    /// cell needs it).
    pub model: Option<ObserverModel>,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            bandwidth: 3.0,
            max_accel: 3.0,
            model: None,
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

/// The heading-frame acceleration (fwd, right, down) per unit roll, pitch
/// and thrust (columns) flown off `plan` = (roll, pitch, thrust) by a
/// vehicle of `mass`: the Jacobian of `−(T/m)·(cφ·sθ, −sφ, cφ·cθ)`. The
/// thrust in the tilt columns is kept ≥ half the weight (a plan in free
/// fall would make the tilt columns vanish). At hover's plan it is the
/// small-angle model `(−g·s_θ, g·s_φ, −s_T/m)`.
pub fn thrust_jacobian(mass: f64, gravity: f64, plan: [f64; 3]) -> Matrix3<f64> {
    let m = mass;
    let (sr, cr) = plan[0].sin_cos();
    let (sp, cp) = plan[1].sin_cos();
    let f = plan[2].max(0.5 * m * gravity) / m;
    Matrix3::new(
        f * sr * sp,
        -f * cr * cp,
        -cr * sp / m,
        f * cr,
        0.0,
        sr / m,
        f * sr * cp,
        f * cr * sp,
        -cr * cp / m,
    )
}

/// The observer's state.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    cfg: ObserverConfig,
    mass: f64,
    gravity: f64,
    thrust_lag_s: f64,
    model: ObserverModel,
    v_hat: Vector3<f64>,
    /// The estimate, NED (with [`ObserverModel::Plan`]: `R_ψ·B·coef` at the
    /// last update).
    d_hat: Vector3<f64>,
    /// With [`ObserverModel::Plan`]: `d` on the basis (fwd, right, thrust
    /// axis).
    coef: Vector3<f64>,
    thrust: f64,
    started: bool,
}

impl DisturbanceObserver {
    /// For a vehicle of `mass` (the model's) under `gravity`, whose thrust
    /// follows its command with a `thrust_lag_s` first-order lag; `cfg.model`
    /// `None` is small-angle (the controller resolves it by mode).
    pub fn new(cfg: ObserverConfig, mass: f64, gravity: f64, thrust_lag_s: f64) -> Self {
        Self {
            cfg,
            mass,
            gravity,
            thrust_lag_s,
            model: cfg.model.unwrap_or(ObserverModel::SmallAngle),
            v_hat: Vector3::zeros(),
            d_hat: Vector3::zeros(),
            coef: Vector3::zeros(),
            thrust: 0.0,
            started: false,
        }
    }

    /// [`thrust_jacobian`] of the observer's vehicle at `plan`.
    pub fn jacobian(&self, plan: [f64; 3]) -> Matrix3<f64> {
        thrust_jacobian(self.mass, self.gravity, plan)
    }

    /// The basis `d` is held on with [`ObserverModel::Plan`] (heading
    /// frame, columns): fwd, right, and the plan's thrust axis (body z,
    /// down at hover; its vertical part kept ≥ 0.3 so `B` inverts).
    fn basis(plan: [f64; 3]) -> Matrix3<f64> {
        let (sr, cr) = plan[0].sin_cos();
        let (sp, cp) = plan[1].sin_cos();
        Matrix3::new(
            1.0,
            0.0,
            cr * sp,
            0.0,
            1.0,
            -sr,
            0.0,
            0.0,
            (cr * cp).max(0.3),
        )
    }

    /// The disturbance estimate, NED, m/s².
    pub fn estimate(&self) -> Vector3<f64> {
        self.d_hat
    }

    /// Advance by `dt` s: `vel_error` the measured velocity minus the
    /// plan's (NED); `flown` the roll and pitch flown minus the plan's and
    /// the thrust commanded minus the plan's (N), over the last `dt`;
    /// `plan` the plan's roll, pitch and thrust they are taken off (the
    /// linearisation point of [`ObserverModel::Plan`]); `yaw` the heading.
    pub fn update(
        &mut self,
        dt: f64,
        vel_error: &Vector3<f64>,
        flown: [f64; 3],
        plan: [f64; 3],
        yaw: f64,
    ) {
        if !self.started {
            self.v_hat = *vel_error;
            self.thrust = flown[2];
            self.started = true;
            return;
        }
        let a = (-dt / self.thrust_lag_s).exp();
        self.thrust = a * self.thrust + (1.0 - a) * flown[2];
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let g = self.gravity;
        let heading = match self.model {
            ObserverModel::SmallAngle => {
                Vector3::new(-g * flown[1], g * flown[0], -self.thrust / self.mass)
            }
            ObserverModel::Plan => {
                self.jacobian(plan) * Vector3::new(flown[0], flown[1], self.thrust)
            }
        };
        let model = rz * heading;
        let w = self.cfg.bandwidth;
        let innov = vel_error - self.v_hat;
        // Semi-implicit Euler: d first, then v with the new d.
        let m = self.cfg.max_accel;
        match self.model {
            ObserverModel::SmallAngle => {
                self.d_hat = (self.d_hat + dt * w * w * innov).map(|x| x.clamp(-m, m));
            }
            ObserverModel::Plan => {
                let b = Self::basis(plan);
                let inv = b.try_inverse().unwrap_or_else(Matrix3::identity);
                let step = inv * (rz.inverse() * innov);
                self.coef = (self.coef + dt * w * w * step).map(|x| x.clamp(-m, m));
                self.d_hat = rz * (b * self.coef);
            }
        }
        self.v_hat += dt * (model + self.d_hat + 2.0 * w * innov);
    }

    /// The roll, pitch and thrust corrections off `plan` (heading frame of
    /// yaw `yaw`) that cancel the estimate: the position loop adds them to
    /// its feed-forward.
    pub fn compensation(&self, plan: [f64; 3], yaw: f64) -> [f64; 3] {
        let g = self.gravity;
        if self.model == ObserverModel::Plan {
            if let Some(inv) = self.jacobian(plan).try_inverse() {
                let c = -(inv * (Self::basis(plan) * self.coef));
                return [c.x, c.y, c.z];
            }
        }
        let (s, c) = yaw.sin_cos();
        let d = self.d_hat;
        // World NED → heading (forward, right, down).
        let fwd = c * d.x + s * d.y;
        let right = -s * d.x + c * d.y;
        [-right / g, fwd / g, self.mass * d.z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plan's roll, pitch and thrust at hover (the tests' 1.6 kg).
    const HOVER: [f64; 3] = [0.0, 0.0, 1.6 * 9.81];

    /// Heading-frame acceleration (fwd, right, down) of thrust `t` at
    /// roll `r`, pitch `p` on a vehicle of mass `m` (gravity left out: it
    /// cancels against the plan's).
    fn thrust_accel(r: f64, p: f64, t: f64, m: f64) -> Vector3<f64> {
        let (sr, cr) = r.sin_cos();
        let (sp, cp) = p.sin_cos();
        -t / m * Vector3::new(cr * sp, -sr, cr * cp)
    }

    fn plan_model() -> ObserverConfig {
        ObserverConfig {
            model: Some(ObserverModel::Plan),
            ..ObserverConfig::default()
        }
    }

    /// A point mass 15 % heavier than modelled, hovering on the plan's
    /// thrust plus the observer's compensation: the estimate converges to
    /// the missing acceleration and the compensation to the missing thrust.
    #[test]
    fn a_heavier_vehicle_is_seen_as_a_downward_disturbance_and_cancelled() {
        let (m, g) = (1.6, 9.81);
        let mut obs = DisturbanceObserver::new(ObserverConfig::default(), m, g, 0.02);
        let (mut v, dt) = (Vector3::zeros(), 0.02);
        for _ in 0..500 {
            let extra = obs.compensation(HOVER, 0.0)[2];
            obs.update(dt, &v, [0.0, 0.0, extra], HOVER, 0.0);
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
        let c = obs.compensation(HOVER, 0.0);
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
            model: None,
        };
        let mut obs = DisturbanceObserver::new(cfg, 1.6, 9.81, 0.02);
        let mut v = Vector3::zeros();
        for _ in 0..1000 {
            obs.update(0.02, &v, [0.0; 3], HOVER, 0.0);
            v.y += 0.02 * 5.0; // 5 m/s² east, uncancelled
        }
        // Clamped at the bound, not wound up.
        assert!((obs.estimate().y - 1.0).abs() < 1e-12);
        // Heading north: east is right, cancelled by rolling left.
        let c = obs.compensation(HOVER, 0.0);
        assert!(
            (c[0] + 1.0 / 9.81).abs() < 1e-9 && c[1].abs() < 1e-9,
            "{c:?}"
        );
        // Heading east: east is forward, cancelled by pitching up.
        let c = obs.compensation(HOVER, std::f64::consts::FRAC_PI_2);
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
            obs.update(0.02, &v, [0.05, 0.0, 0.0], HOVER, yaw);
            // Roll right in heading `yaw`: accelerate along its right axis.
            v += 0.02 * 9.81 * 0.05 * Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
        }
        assert!(obs.estimate().norm() < 0.05, "{}", obs.estimate());
    }

    /// At hover's plan the two models are one.
    #[test]
    fn at_hover_the_plan_model_is_the_small_angle_one() {
        let obs = DisturbanceObserver::new(plan_model(), 1.6, 9.81, 0.02);
        let j = obs.jacobian(HOVER);
        let want = Matrix3::new(0.0, -9.81, 0.0, 9.81, 0.0, 0.0, 0.0, 0.0, -1.0 / 1.6);
        assert!((j - want).norm() < 1e-12, "{j}");
    }

    /// The burst at the entrance: the plan tilted 0.42 rad, the loop flying
    /// 4 N less thrust and 0.06 rad more pitch than the plan (a vertical
    /// recovery). The small-angle model about hover misses that part of the
    /// acceleration by tenths of m/s² and takes it for a force; about the
    /// plan only the second-order rest is left.
    #[test]
    fn a_correction_flown_off_a_tilted_plan_is_not_taken_for_a_force() {
        let (m, g) = (1.6, 9.81);
        let plan = [-0.35, -0.23, 18.6];
        let flown = [0.01, -0.06, -4.0];
        let truth = thrust_accel(
            plan[0] + flown[0],
            plan[1] + flown[1],
            plan[2] + flown[2],
            m,
        ) - thrust_accel(plan[0], plan[1], plan[2], m);
        let yaw = 0.4;
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let run = |cfg: ObserverConfig| {
            let mut obs = DisturbanceObserver::new(cfg, m, g, 0.02);
            let mut v = Vector3::zeros();
            for _ in 0..150 {
                obs.update(0.02, &v, flown, plan, yaw);
                v += 0.02 * (rz * truth);
            }
            obs.estimate().norm()
        };
        let small = run(ObserverConfig::default());
        let about_plan = run(plan_model());
        assert!(small > 0.3, "small-angle {small}");
        assert!(
            about_plan < 0.4 * small,
            "plan {about_plan}, small-angle {small}"
        );
    }

    /// A vehicle 15 % heavier than modelled on a plan whose pitch turns
    /// from 0 to 0.4 rad and back (the corridor): its error is along the
    /// thrust axis, so on the plan's basis it is one constant, cancelled by
    /// thrust alone, however the tilt turns.
    #[test]
    fn a_heavier_vehicle_on_a_turning_plan_is_cancelled_by_thrust_alone() {
        let (m, g, dt) = (1.6, 9.81, 0.02);
        let mut obs = DisturbanceObserver::new(plan_model(), m, g, 0.02);
        let mut v = Vector3::zeros();
        let mut thrust = m * g;
        let (mut worst_tilt, mut worst_accel) = (0.0f64, 0.0f64);
        for k in 0..1000 {
            let pitch = 0.2 * (1.0 - (k as f64 * dt * 0.8).cos());
            let plan = [0.0, pitch, m * g / pitch.cos()];
            let c = obs.compensation(plan, 0.0);
            // The thrust flown follows its command with the observer's lag.
            let cmd = plan[2] + c[2];
            thrust = cmd + (thrust - cmd) * (-dt / 0.02f64).exp();
            let accel = thrust_accel(c[0], pitch + c[1], thrust, 1.15 * m)
                - thrust_accel(0.0, pitch, plan[2], m);
            obs.update(dt, &v, c, plan, 0.0);
            v += dt * accel;
            if k > 250 {
                worst_tilt = worst_tilt.max(c[0].abs().max(c[1].abs()));
                worst_accel = worst_accel.max(accel.norm());
            }
        }
        assert!(worst_tilt < 3e-4, "tilt compensation {worst_tilt}");
        assert!(worst_accel < 0.06, "residual acceleration {worst_accel}");
    }
}
