//! The flight controller's own attitude controller, PX4-like: a P loop on the
//! quaternion error gives a body-rate setpoint, a rate PID gives an angular
//! acceleration, the inertia at the NOMINAL arm length turns it into a
//! torque, and [`Effectiveness::allocate`] at the NOMINAL arm length turns
//! thrust and torque into motor speeds.
//!
//! It is deliberately not morph-aware: it never learns that the arm moved.
//! That is what the service's `attitude` mode is compared against. It is
//! built from the airframe it flies (the plant's vehicle), as a real FC's
//! loop is tuned on its own airframe; the service's model of the vehicle
//! may differ from it (model error), the FC's does not.

use crate::plant::PlantState;
use morphlink_vehicle::{ActuatorScaling, Effectiveness, Vehicle};
use nalgebra::{UnitQuaternion, Vector3, Vector4};

/// Gains, per body axis (roll, pitch, yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeGains {
    /// Attitude P: rate setpoint per rad of error, 1/s.
    pub att_p: Vector3<f64>,
    /// Rate P: angular acceleration per rad/s of rate error, 1/s.
    pub rate_p: Vector3<f64>,
    /// Rate I, 1/s².
    pub rate_i: Vector3<f64>,
    /// Rate D on the measured rate (not the error, so setpoint steps do not
    /// kick), dimensionless.
    pub rate_d: Vector3<f64>,
    /// Limit of the rate integrator, rad/s².
    pub integrator_limit: Vector3<f64>,
    /// Rate setpoint limits, rad/s.
    pub rate_max: Vector3<f64>,
}

impl Default for AttitudeGains {
    /// Tuned on the nominal 0.18 m arm: a roll/pitch loop with poles of
    /// s² + 18 s + 18·6 (ω_n ≈ 10.4 rad/s, ζ ≈ 0.87) and a slower yaw.
    fn default() -> Self {
        Self {
            att_p: Vector3::new(6.0, 6.0, 3.0),
            rate_p: Vector3::new(18.0, 18.0, 10.0),
            rate_i: Vector3::new(2.0, 2.0, 1.0),
            rate_d: Vector3::new(0.0, 0.0, 0.0),
            integrator_limit: Vector3::new(2.0, 2.0, 1.0),
            rate_max: Vector3::new(3.5, 3.5, 1.5),
        }
    }
}

/// The FC's attitude controller.
#[derive(Debug, Clone)]
pub struct AttitudeController {
    gains: AttitudeGains,
    inertia_nominal: Vector3<f64>,
    eff_nominal: Effectiveness,
    scaling: ActuatorScaling,
    motor_time_constant: f64,
    integral: Vector3<f64>,
    last_rate: Option<Vector3<f64>>,
}

impl AttitudeController {
    /// The loop of an FC flying `airframe` (the plant's vehicle: every
    /// simulated FC, in `morphlink-sitl` and in `flight::fly`, is built
    /// this one way).
    pub fn new(airframe: &Vehicle, gains: AttitudeGains) -> Self {
        let l = airframe.arm.nominal;
        Self {
            gains,
            inertia_nominal: airframe.inertia_diag(l),
            eff_nominal: airframe.effectiveness(l),
            scaling: ActuatorScaling::new(airframe),
            motor_time_constant: airframe.motor.time_constant,
            integral: Vector3::zeros(),
            last_rate: None,
        }
    }

    pub fn gains(&self) -> &AttitudeGains {
        &self.gains
    }

    /// The thrust (N) a SET_ATTITUDE_TARGET's normalized `thrust` asks of
    /// this airframe: the sender scaled it on ITS model of the vehicle, so
    /// a thrust-coefficient error shows here as it would on a real FC.
    pub fn thrust_of(&self, normalized: f32) -> f64 {
        self.scaling.normalized_to_thrust(normalized)
    }

    /// Forget the integrator and the rate history (on arming, on the ground).
    pub fn reset(&mut self) {
        self.integral = Vector3::zeros();
        self.last_rate = None;
    }

    /// Body-rate setpoint for attitude `target` (body → NED) at `state`.
    pub fn rate_setpoint(&self, state: &PlantState, target: &UnitQuaternion<f64>) -> Vector3<f64> {
        let err = state.attitude.inverse() * target;
        let q = err.quaternion();
        // Shortest way round: q and −q are the same rotation.
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        let e = Vector3::new(q.i, q.j, q.k) * (2.0 * sign);
        let sp = self.gains.att_p.component_mul(&e);
        sp.zip_map(&self.gains.rate_max, |s, m| s.clamp(-m, m))
    }

    /// Motor speed commands (rad/s) for attitude `target` and total thrust
    /// `thrust` (N), one control period `dt` (s) after the previous call.
    pub fn update(
        &mut self,
        state: &PlantState,
        target: &UnitQuaternion<f64>,
        thrust: f64,
        dt: f64,
    ) -> [f64; 4] {
        let target_ok = target.coords.iter().all(|x| x.is_finite());
        let target = if target_ok { *target } else { state.attitude };
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 1e-3 };
        let omega = state.body_rate;
        let rate_sp = self.rate_setpoint(state, &target);
        let err = rate_sp - omega;
        if state.on_ground {
            // PX4 keeps the integrators at zero while landed.
            self.integral = Vector3::zeros();
        } else {
            self.integral += self.gains.rate_i.component_mul(&err) * dt;
            self.integral = self
                .integral
                .zip_map(&self.gains.integrator_limit, |x, m| x.clamp(-m, m));
        }
        let d = match self.last_rate {
            Some(prev) => -self.gains.rate_d.component_mul(&(omega - prev)) / dt,
            None => Vector3::zeros(),
        };
        self.last_rate = Some(omega);
        let accel = self.gains.rate_p.component_mul(&err) + self.integral + d;
        let torque = self.inertia_nominal.component_mul(&accel);
        let alloc = self
            .eff_nominal
            .allocate(&Vector4::new(thrust, torque.x, torque.y, torque.z));
        let mut out = [0.0; 4];
        for (o, w2) in out.iter_mut().zip(alloc.w2.iter()) {
            *o = w2.sqrt();
        }
        out
    }

    /// The stated 2 % settling time of a small roll step at the nominal arm,
    /// s: the envelope of the cascaded P / rate-P loop
    /// (s² + k_r·s + k_r·k_a) plus three motor time constants for the lag
    /// the linear model leaves out.
    pub fn settling_time(&self) -> f64 {
        let (ka, kr) = (self.gains.att_p.x, self.gains.rate_p.x);
        let wn = (ka * kr).sqrt();
        let z = kr / (2.0 * wn);
        let envelope = if z < 1.0 {
            4.0 / (z * wn)
        } else {
            4.0 / (wn * (z - (z * z - 1.0).sqrt()))
        };
        envelope + 3.0 * self.motor_time_constant
    }
}
