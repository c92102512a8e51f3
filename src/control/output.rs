//! What leaves the controller: the commands of one step and what each
//! loop did to produce them.

use super::mpc;
use super::qp::QpStatus;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// One loop's last solve: totals, moves, bounds on the totals, QP outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopDiagnostics {
    /// Total input applied (position: φ, θ, T; attitude: τ1..3).
    pub u: [f64; 3],
    /// Its change from the previous step of the loop.
    pub du: [f64; 3],
    pub u_min: [f64; 3],
    pub u_max: [f64; 3],
    pub du_min: [f64; 3],
    pub du_max: [f64; 3],
    pub status: QpStatus,
    pub iterations: usize,
    pub solve_time_s: f64,
    pub fallback: bool,
}

impl LoopDiagnostics {
    /// Clamp the loop's total `u` so its move from `applied` stays within
    /// ±`dmax` and the total within [`lo`, `hi`] (the physical bound wins
    /// over the move bound), whatever a filter or a fallback produced; then
    /// describe the step (`first`: no previous step, so no move).
    pub(super) fn bound_move(
        u: &mut [f64; 3],
        applied: &[f64; 3],
        (lo, hi, dmax): ([f64; 3], [f64; 3], [f64; 3]),
        first: bool,
        step: &mpc::MpcStep,
        solve_time_s: f64,
    ) -> Self {
        for k in 0..3 {
            let d = (u[k] - applied[k]).clamp(-dmax[k], dmax[k]);
            u[k] = (applied[k] + d).clamp(lo[k], hi[k]);
        }
        let du: [f64; 3] = std::array::from_fn(|k| u[k] - applied[k]);
        Self {
            u: *u,
            du: if first { [0.0; 3] } else { du },
            u_min: lo,
            u_max: hi,
            du_min: dmax.map(|v| -v),
            du_max: dmax,
            status: step.status,
            iterations: step.iterations,
            solve_time_s,
            fallback: step.fallback,
        }
    }

    pub(super) fn empty() -> Self {
        Self {
            u: [0.0; 3],
            du: [0.0; 3],
            u_min: [0.0; 3],
            u_max: [0.0; 3],
            du_min: [0.0; 3],
            du_max: [0.0; 3],
            status: QpStatus::Solved,
            iterations: 0,
            solve_time_s: 0.0,
            fallback: false,
        }
    }

    /// Worst violation of the bounds by `u` and `du` (0 inside).
    pub fn violation(&self) -> (f64, f64) {
        let mut vu: f64 = 0.0;
        let mut vd: f64 = 0.0;
        for i in 0..3 {
            vu = vu
                .max(self.u[i] - self.u_max[i])
                .max(self.u_min[i] - self.u[i]);
            vd = vd
                .max(self.du[i] - self.du_max[i])
                .max(self.du_min[i] - self.du[i]);
        }
        (vu, vd)
    }
}

/// What happened in one controller step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDiagnostics {
    /// The position loop ran in this call.
    pub position_updated: bool,
    /// The position loop's last solve (held between its updates).
    pub position: LoopDiagnostics,
    /// The attitude loop's solve (`None` in `Attitude` mode).
    pub attitude: Option<LoopDiagnostics>,
    /// The plan's flat output mapped to a state (false: hover feed-forward
    /// used because the flatness map was singular at this instant).
    pub feedforward_ok: bool,
    /// Feed-forward (plan) roll, pitch, yaw, rad.
    pub reference_rpy: [f64; 3],
    /// The attitude target (feed-forward + position correction), rad.
    pub target_rpy: [f64; 3],
    /// Rotation angle between the estimate and the attitude target, rad.
    pub attitude_error: f64,
    /// The allocation had to clip thrust or torques.
    pub allocation_clipped: bool,
    /// The estimate was not finite: the last outputs were held.
    pub bad_estimate: bool,
}

/// The controller's commands for one attitude step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Body → world attitude to fly (feed-forward + position correction).
    pub attitude_target: UnitQuaternion<f64>,
    /// Total thrust, N.
    pub thrust: f64,
    /// Body torques, N·m: the attitude MPC's in `Direct` mode, the
    /// feed-forward's in `Attitude` mode (informational there).
    pub torque: Vector3<f64>,
    /// Motor speeds, rad/s, from the saturating allocation of `thrust` and
    /// `torque` (in `Attitude` mode what the feed-forward implies; the FC
    /// allocates itself).
    pub motor_speed: [f64; 4],
    /// Servo angle, rad.
    pub servo_angle: f64,
    pub diagnostics: StepDiagnostics,
}
