//! The attitude loop (seed eq. 20): its LPV model, rebuilt from the arm
//! length at every step, and its step.

use super::controller::augmented_state;
use super::feedforward::Feedforward;
use super::mpc::MoveBounds;
use super::qp::QpStatus;
use super::{Controller, Estimate, LoopDiagnostics};
use crate::planner::trajectory::Trajectory;
use morphlink_vehicle::Vehicle;
use nalgebra::{DMatrix, Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::time::Instant;

/// The attitude loop's model: per body axis the rotation error is a double
/// integrator of the achieved angular acceleration s, which follows the
/// commanded torque correction through the motors' first-order lag:
/// `ë = s`, `ṡ = (δτ/I(l) − s)/τ_m`. State (e, ė, s), input δτ; only B
/// depends on the arm length (the LPV part).
pub(super) fn attitude_model(tau_m: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut a = DMatrix::zeros(9, 9);
    let mut c = DMatrix::zeros(3, 9);
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        a[(3 + i, 6 + i)] = 1.0;
        a[(6 + i, 6 + i)] = -1.0 / tau_m;
        c[(i, i)] = 1.0;
    }
    (a, c)
}

/// The attitude loop's input matrix at arm length `l`: diag(1/(I(l)·τ_m))
/// on the lag rows.
pub fn attitude_input_matrix(v: &Vehicle, l: f64) -> DMatrix<f64> {
    let i = v.inertia_diag(l);
    let tau_m = v.motor.time_constant;
    let mut b = DMatrix::zeros(9, 3);
    for k in 0..3 {
        b[(6 + k, k)] = 1.0 / (i[k] * tau_m);
    }
    b
}

/// log(R) as a rotation vector. Through the quaternion: the matrix route
/// takes acos of a trace that round-off can push past 1 (NaN) for the small
/// errors a tracking loop lives on.
pub(super) fn vee_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let v = q.scaled_axis();
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        Vector3::zeros()
    }
}

impl Controller {
    /// Run the attitude loop; returns the total torque.
    pub(super) fn attitude_step(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        t: f64,
        ff0: &Feedforward,
        r_target: &Matrix3<f64>,
        thrust: f64,
    ) -> (Vector3<f64>, LoopDiagnostics) {
        let nu = self.cfg.nu;
        let l = est.arm.clamp(self.vehicle.arm.min, self.vehicle.arm.max);
        // LPV rebuild: B(l) = [0; diag(1/I(l))], then H, M and its factor.
        let b = attitude_input_matrix(&self.vehicle, l);
        let rebuild_ok = self.att_mpc.set_input_matrix(&b).is_ok();
        let r = est.attitude.to_rotation_matrix().into_inner();
        let e = vee_log(&(r_target.transpose() * r));
        let ed = est.body_rate - ff0.body_rate;
        let first = self.att_x_prev.is_none();
        let inertia = self.vehicle.inertia_diag(l);
        if first {
            self.att_applied = ff0.torque.into();
            self.att_correction = [0.0; 3];
            self.att_lag_state = [0.0; 3];
        } else {
            let a = (-self.dt_att / self.vehicle.motor.time_constant).exp();
            for k in 0..3 {
                self.att_lag_state[k] =
                    a * self.att_lag_state[k] + (1.0 - a) * self.att_correction[k] / inertia[k];
            }
        }
        let sl = self.att_lag_state;
        let x = [e.x, e.y, e.z, ed.x, ed.y, ed.z, sl[0], sl[1], sl[2]];
        let prev = self.att_x_prev.unwrap_or(x);
        let xa: [f64; 12] = augmented_state(&x, &prev);
        let lim = self.vehicle.effectiveness(l).torque_limits(thrust);
        let frac = self.cfg.torque_step_fraction;
        let lo = [-lim.x, -lim.y, -lim.z];
        let hi = [lim.x, lim.y, lim.z];
        let dmax = [frac * lim.x, frac * lim.y, frac * lim.z];
        let prev_ff: [f64; 3] =
            std::array::from_fn(|k| self.att_applied[k] - self.att_correction[k]);
        let torques = (0..nu).map(|i| {
            if i == 0 {
                ff0.torque.into()
            } else {
                self.feedforward(reference, t + i as f64 * self.dt_att)
                    .torque
                    .into()
            }
        });
        let bounds = MoveBounds::around_feedforward(lo, hi, dmax, prev_ff, torques);
        let start = Instant::now();
        let mut step = self.att_mpc.solve(&xa, None, &self.att_correction, &bounds);
        if !rebuild_ok {
            step.fallback = true;
            step.status = QpStatus::NumericalError;
        }
        let solve_time = start.elapsed().as_secs_f64();
        if step.fallback {
            self.fallbacks[1] += 1;
        }
        let tau_ff: [f64; 3] = ff0.torque.into();
        let mut u: [f64; 3] =
            std::array::from_fn(|k| tau_ff[k] + self.att_correction[k] + step.du[k]);
        if let Some(f) = self.att_filter.as_mut() {
            u = f.apply(u);
        }
        let diag = LoopDiagnostics::bound_move(
            &mut u,
            &self.att_applied,
            (lo, hi, dmax),
            first,
            &step,
            solve_time,
        );
        self.att_solve_time = solve_time;
        self.att_applied = u;
        self.att_correction = std::array::from_fn(|k| u[k] - tau_ff[k]);
        self.att_x_prev = Some(x);
        (Vector3::from(u), diag)
    }
}
