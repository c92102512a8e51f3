//! The dual-loop augmented MPC of seed §2.3 with flatness feed-forward.
//!
//! # Structure
//! - **Feed-forward.** At every instant the plan's flat output
//!   (`Trajectory::flat_output`) gives, through `FlatState::from_flat`, the
//!   attitude, body rates, thrust and torques that fly the plan exactly. The
//!   MPCs only correct deviations around that feed-forward.
//! - **Position loop** (LTI, seed eq. 19), every `attitude_rate / position_rate`
//!   calls. State: the position and velocity error rotated into the heading
//!   frame (forward, right, down of the planned yaw) and the achieved
//!   corrections; inputs: corrections `δφ, δθ, δT` to the feed-forward roll,
//!   pitch and thrust. Linearized about hover, as the seed does:
//!   `ë_fwd = −g·s_θ`, `ë_right = g·s_φ`, `ë_down = −s_T/m`. Unlike the seed,
//!   the attitude and thrust follow the commands through a first-order lag
//!   (`ṡ = (δu − s)/τ`, `attitude_lag_s`): without it the velocity-form MPC
//!   believes a move acts at once, keeps adding moves while the inner loop
//!   catches up, and oscillates on the plant. The lag state comes from an
//!   internal model of the applied corrections (no noisy differencing) in
//!   `Direct` mode, from the estimate (measured − plan attitude) in
//!   `Attitude` mode (`measured_lag_state`).
//! - **`Attitude` mode** hands the target and thrust to an FC attitude
//!   controller that follows with ~0.17 s of lag and is blind to the plan:
//!   the feed-forward roll/pitch is sampled that far ahead
//!   (`feedforward_lead_s`) and the position horizon is 0.8 s
//!   (`position_ny`); with the 0.4 s one a 5 cm hover offset diverges.
//!   About the reference instead of hover the gains carry cos-of-tilt
//!   factors (within 5 % below 18° of tilt); keeping the hover Jacobian keeps
//!   the loop LTI, so its prediction matrices and Hessian factor are computed
//!   once, and the embedded integrator absorbs the rest.
//! - **Attitude loop** (LPV, seed eq. 20), every call. State: the rotation
//!   error to the attitude target `log(R_tᵀR)` in body axes, the body-rate
//!   error to the feed-forward rates, and the achieved angular acceleration;
//!   inputs: torque corrections `δτ` to the feed-forward torques (which
//!   already hold `ω×Iω` and `İ(l)ω`). Model `ë = s`,
//!   `ṡ = (δτ/I(l) − s)/τ_m` (seed eq. 7 plus the motors' lag τ_m). The
//!   input matrix `diag(1/(I(l)·τ_m))` is rebuilt from the measured arm
//!   length at every step (H, M and its factor follow), and so are the
//!   torque bounds `Effectiveness::torque_limits(T)` of `B(l)` (seed Fig. 7b).
//! - **Constraints hold on the totals** (feed-forward + correction): the
//!   bounds handed to the QP are the physical ones minus the feed-forward at
//!   each step of the control horizon, and the move bounds minus the
//!   feed-forward's own change. Position loop: `|φ|, |θ| ≤ tilt_max`,
//!   `T ∈ vehicle.thrust_range()` (the motors' real range, not the seed's
//!   unreachable [0, 2mg]) less a headroom at both ends that keeps torque
//!   authority (`thrust_headroom`, 15 % of the range by default), `|Δφ|, |Δθ| ≤ 0.6·tilt_max`, `|ΔT| ≤ 0.6·mg` per
//!   position step, and `|Δφ|, |Δθ| ≤ tilt_rate_max·Δt` (3 rad/s, so
//!   the attitude loop can follow and brake). Attitude loop: `|τᵢ| ≤ torque_limits(T)ᵢ` at the current
//!   arm length and `|Δτᵢ| ≤ torque_step_fraction·torque_limits(T)ᵢ` per
//!   attitude step (the seed moves both with `l`, Fig. 7b, 7c).
//! - **QP.** Each step solves the condensed ΔU problem (9 variables, 36
//!   rows for nu = 3) with the dense dual active-set solver in [`qp`]; an
//!   infeasible or failed QP applies the saturated unconstrained move and is
//!   counted ([`Controller::fallback_count`]), never a panic.
//! - **Allocation.** Thrust and torques go to squared motor speeds through
//!   `B(l)⁻¹` with `Effectiveness::allocate`: thrust is kept first, then roll
//!   and pitch (each on its own motor pair), and yaw gets what margin is
//!   left; then the speed limits.
//! - **Arm.** The servo angle comes from the plan's `l, l̇, l̈` through the
//!   inverse of seed eq. 8 (`ArmServo::command`), then the servo's slew limit.
//!
//! # Rates
//! Defaults 50 Hz (position) and 250 Hz (attitude). The attitude loop must
//! be several times faster than the position loop it serves and slower than
//! what the motors follow: a 15 ms motor lag allows ~20 rad/s of attitude
//! bandwidth, which at 250 Hz is 12 samples per closed-loop time constant and
//! keeps ny = 20 covering 80 ms, the motor-plus-attitude settling time. At
//! 50 Hz the position horizon ny = 20 spans 0.4 s, a little over one
//! closed-loop time constant of the ~3 rad/s position loop. The position loop
//! has to run at an integer fraction of the attitude rate.

pub mod estimator;
pub mod governor;
pub mod median;
pub mod mpc;
pub mod observer;
pub mod pilot;
pub mod qp;

use crate::planner::trajectory::Trajectory;
pub use governor::{GovernorConfig, GovernorError, PlanClock, ReferenceGovernor};
use median::MedianFilter;
use morphlink_vehicle::{frames, ArmServo, FlatState, Vehicle};
use mpc::{AugmentedMpc, MoveBounds, MpcError};
use nalgebra::{DMatrix, Matrix3, Rotation3, UnitQuaternion, Vector3, Vector4};
pub use observer::{DisturbanceObserver, ObserverConfig};
use qp::QpStatus;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What leaves the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OutputMode {
    /// Both loops run here: motor speeds and the servo go out every
    /// attitude step.
    #[default]
    Direct,
    /// Only the position loop runs here: attitude target and thrust go out,
    /// the flight controller's own attitude controller flies.
    Attitude,
}

/// MPC weights of one loop (per axis).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopWeights {
    /// Weights of the outputs in `(Rs − Y)ᵀQ̄(Rs − Y)`, per predicted step.
    /// Position loop: forward, right, down error (1/m²). Attitude loop:
    /// roll, pitch, yaw error (1/rad²).
    pub output: [f64; 3],
    /// Weights of the moves in `ΔUᵀW̄ΔU`, per move. Position loop: Δφ, Δθ
    /// (1/rad²), ΔT (1/N²). Attitude loop: Δτ1..3 (1/(N·m)²).
    pub moves: [f64; 3],
}

/// Controller settings. `Default` is the tuned configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    pub position_rate_hz: f64,
    pub attitude_rate_hz: f64,
    /// Prediction horizon (steps), both loops unless `position_ny` /
    /// `attitude_ny` say otherwise.
    pub ny: usize,
    /// Prediction horizon (steps) of the attitude loop alone. `None`
    /// (default): `ny`. Measured (issue 10 item 6, examples/control_chatter,
    /// docs/benchmarks.md): with 20 (80 ms, a third of its period) the loop
    /// does not see its own 4–5 Hz yaw mode, which the sensor noise rings
    /// (yaw torque peak 4.4 Hz, motor jitter 0.87–1.41 % of range); 40
    /// removes the peak (jitter 0.69–0.89 %) but slows the recovery from
    /// large sideways bursts (a 0.3 m one at 3 s back in 3.5 s or more), so
    /// it is not the default yet.
    pub attitude_ny: Option<usize>,
    /// Control horizon (moves), both loops.
    pub nu: usize,
    pub position_weights: LoopWeights,
    pub attitude_weights: LoopWeights,
    /// Odd median window applied to each loop's inputs (seed Fig. 6); `None`
    /// = off. Costs `(w − 1)/2` samples of delay per loop.
    pub median_filter: Option<usize>,
    pub mode: OutputMode,
    /// |Δτᵢ| per attitude step as a fraction of that step's torque bound.
    pub torque_step_fraction: f64,
    /// Fraction of the motors' thrust range kept free at each end for the
    /// torques: at either end of the range `torque_limits(T)` is zero and the
    /// attitude loop has no authority, so the position loop's thrust bound is
    /// `[T_min + h·(T_max − T_min), T_max − h·(T_max − T_min)]`.
    pub thrust_headroom: f64,
    /// The headroom while the vehicle tracks its plan (position error below
    /// 0.05 m), growing linearly to `thrust_headroom` at 0.2 m. Model error
    /// (a vehicle 15 % heavier, 10 % less thrust) needs the thrust range's
    /// ends to fly the plan; a burst needs the torque authority that the
    /// headroom keeps. `None`: `thrust_headroom` always.
    pub thrust_headroom_tracking: Option<f64>,
    /// Time constants (s) of the first-order lag with which the attitude and
    /// thrust follow the position loop's commands (roll/pitch, thrust); part
    /// of the position model (see the module doc). `None`: 0.04 s / 0.02 s
    /// in `Direct` mode (this crate's attitude loop), 0.17 s / 0.02 s in
    /// `Attitude` mode (the FC's default attitude controller).
    pub attitude_lag_s: Option<[f64; 2]>,
    /// How far ahead (s) of the plan the feed-forward roll/pitch/thrust
    /// handed out is sampled. The position model lags only the correction:
    /// it assumes the feed-forward itself is flown on time. That holds for
    /// this crate's attitude loop (it feeds the plan's torques forward) but
    /// not for an FC attitude controller that only sees an attitude target,
    /// which follows it with about its closed-loop lag. Sampling the plan
    /// that much ahead puts the achieved attitude back on the plan. `None`:
    /// 0 in `Direct` mode, 0.17 s / 0.02 s (the lags) in `Attitude` mode.
    pub feedforward_lead_s: Option<[f64; 2]>,
    /// Prediction horizon (steps) of the position loop alone. `None`: `ny`
    /// in `Direct` mode, 40 (0.8 s at 50 Hz) in `Attitude` mode: with the
    /// FC's 0.17 s lag, 0.4 s is too short to see the response of a tilt and
    /// the loop oscillates and diverges (a 5 cm offset in hover grows).
    pub position_ny: Option<usize>,
    /// Take the position model's achieved roll/pitch (the lag state) from
    /// the estimate (measured attitude − plan attitude) instead of
    /// propagating it from the commanded corrections. `None`: off in
    /// `Direct` mode (its attitude loop follows the model closely), on in
    /// `Attitude` mode (the FC follows a first-order lag only roughly, and
    /// an open-loop lag state drifts from what it actually flies).
    pub measured_lag_state: Option<bool>,
    /// Tilt rate (rad/s) the position loop's roll/pitch target may move at,
    /// on top of the vehicle's per-step bound (0.6·tilt_max per step is
    /// 19 rad/s at 50 Hz). A large burst otherwise swings the target faster
    /// than the torque-limited attitude loop can follow and brake: it
    /// overshoots past tilt_max and the vehicle tumbles (a 0.24 m sideways
    /// burst did; 3 rad/s lifts that to 0.45 m, see docs/benchmarks.md).
    /// `None`: no extra bound.
    pub tilt_rate_max: Option<f64>,
    /// Attitude priority in `Direct` mode: while the attitude is far off
    /// its target the collective thrust is held in the band about
    /// mid-range where the torque bounds are at least this fraction of
    /// their largest (mid-range) value, so the attitude loop can brake
    /// (`Controller::attitude_priority_thrust`). `None`: off (the thrust
    /// headroom only).
    pub attitude_priority: Option<f64>,
    /// Disturbance observer of the position loop ([`observer`]): a constant
    /// force error (mass, thrust coefficient, wind, drag) estimated from the
    /// velocity and cancelled through the feed-forward. `None`: off (the
    /// MPC's embedded integrator alone).
    pub disturbance_observer: Option<ObserverConfig>,
    /// The position error the position loop acts on is clamped to this
    /// (m; horizontal norm and vertical apart), as PX4 bounds the velocity
    /// setpoint its position P-gain asks: beyond it the loop closes the gap
    /// at a bounded speed it can still brake from inside its 0.4 s horizon.
    /// Unclamped, a 0.6 m sideways burst drives the tilt between its
    /// bounds for 20 s (3.7 m swings). Also the embedded integrator's
    /// anti-windup: it sums the clamped error. `None` (default): unclamped.
    pub position_error_max: Option<f64>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            position_rate_hz: 50.0,
            attitude_rate_hz: 250.0,
            ny: 20,
            attitude_ny: None,
            nu: 3,
            // Tuned on the SITL plant with the seed's noise: lighter move
            // weights react faster but pass the measurement noise (it reaches
            // the inputs through the proportional path) and saturate the
            // torques; heavier ones leave the 0.4 s horizon too short to see
            // the response and the loop turns integral-only and oscillates.
            position_weights: LoopWeights {
                output: [1.0, 1.0, 1.0],
                moves: [10.0, 10.0, 0.003],
            },
            attitude_weights: LoopWeights {
                output: [400.0, 400.0, 100.0],
                moves: [100.0, 100.0, 100.0],
            },
            median_filter: None,
            mode: OutputMode::Direct,
            torque_step_fraction: 0.6,
            thrust_headroom: 0.15,
            // mission/perturbed: mass +15 % sags 0.41 m into the corridor
            // wall with 0.15 throughout, 0.012 m with 0.05 while tracking.
            thrust_headroom_tracking: Some(0.05),
            attitude_lag_s: None,
            feedforward_lead_s: None,
            position_ny: None,
            measured_lag_state: None,
            tilt_rate_max: Some(3.0),
            // Issue 10 sweep (docs/benchmarks.md): 0 tumbles where the
            // headroom alone tumbled 48 of 120 Direct flights.
            attitude_priority: Some(0.7),
            disturbance_observer: Some(ObserverConfig::default()),
            // Measured (docs/benchmarks.md): 0.3–0.6 m end the 20 s swing of
            // a 0.6–1.0 m sideways burst but the slower return then runs
            // out the governor's hold (flight incomplete): not the default.
            position_error_max: None,
        }
    }
}

/// Why a controller could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("{name} must be finite and > 0 (got {value})")]
    Rate { name: &'static str, value: f64 },
    #[error("attitude rate {attitude} Hz must be an integer multiple of the position rate {position} Hz")]
    RateRatio { attitude: f64, position: f64 },
    #[error("median window must be odd and in 1..=63 (got {0})")]
    MedianWindow(usize),
    #[error("torque_step_fraction must be in (0, 1] (got {0})")]
    TorqueStep(f64),
    #[error("attitude_lag_s must be finite and > 0 (got {0:?})")]
    Lag([f64; 2]),
    #[error("feedforward_lead_s must be finite and ≥ 0 (got {0:?})")]
    Lead([f64; 2]),
    #[error("position_error_max must be finite and > 0 (got {0})")]
    ErrorMax(f64),
    #[error("tilt_rate_max must be finite and > 0 (got {0})")]
    TiltRate(f64),
    #[error("attitude_priority must be in [0, 1) (got {0})")]
    AttitudePriority(f64),
    #[error("disturbance_observer needs a finite bandwidth > 0 and max_accel ≥ 0 (got {0:?})")]
    Observer(ObserverConfig),
    #[error("thrust_headroom must be in [0, 0.5) (got {0})")]
    ThrustHeadroom(f64),
    #[error("thrust_headroom_tracking must be in [0, thrust_headroom] (got {0})")]
    ThrustHeadroomTracking(f64),
    #[error(transparent)]
    Mpc(#[from] MpcError),
}

impl ControlConfig {
    /// Check the settings; returns the number of attitude steps per
    /// position step.
    pub fn validate(&self) -> Result<usize, ControlError> {
        for (name, value) in [
            ("position_rate_hz", self.position_rate_hz),
            ("attitude_rate_hz", self.attitude_rate_hz),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ControlError::Rate { name, value });
            }
        }
        let ratio = self.attitude_rate_hz / self.position_rate_hz;
        let k = ratio.round();
        if k < 1.0 || (ratio - k).abs() > 1e-9 * ratio {
            return Err(ControlError::RateRatio {
                attitude: self.attitude_rate_hz,
                position: self.position_rate_hz,
            });
        }
        if let Some(w) = self.median_filter {
            if w % 2 == 0 || w == 0 || w > 63 {
                return Err(ControlError::MedianWindow(w));
            }
        }
        if !(self.torque_step_fraction > 0.0 && self.torque_step_fraction <= 1.0) {
            return Err(ControlError::TorqueStep(self.torque_step_fraction));
        }
        if !(self.thrust_headroom >= 0.0 && self.thrust_headroom < 0.5) {
            return Err(ControlError::ThrustHeadroom(self.thrust_headroom));
        }
        if let Some(h) = self.thrust_headroom_tracking {
            if !(h >= 0.0 && h <= self.thrust_headroom) {
                return Err(ControlError::ThrustHeadroomTracking(h));
            }
        }
        if let Some(l) = self.attitude_lag_s {
            if l.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(ControlError::Lag(l));
            }
        }
        if let Some(a) = self.attitude_priority {
            if !(a.is_finite() && (0.0..1.0).contains(&a)) {
                return Err(ControlError::AttitudePriority(a));
            }
        }
        if let Some(o) = self.disturbance_observer {
            if !o.is_valid() {
                return Err(ControlError::Observer(o));
            }
        }
        if let Some(m) = self.position_error_max {
            if !(m.is_finite() && m > 0.0) {
                return Err(ControlError::ErrorMax(m));
            }
        }
        if let Some(r) = self.tilt_rate_max {
            if !(r.is_finite() && r > 0.0) {
                return Err(ControlError::TiltRate(r));
            }
        }
        if let Some(l) = self.feedforward_lead_s {
            if l.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(ControlError::Lead(l));
            }
        }
        if let Some(ny) = self.position_ny {
            if self.nu == 0 || self.nu > ny {
                return Err(MpcError::Horizon { ny, nu: self.nu }.into());
            }
        }
        if let Some(ny) = self.attitude_ny {
            if self.nu == 0 || self.nu > ny {
                return Err(MpcError::Horizon { ny, nu: self.nu }.into());
            }
        }
        if self.nu == 0 || self.nu > self.ny {
            return Err(MpcError::Horizon {
                ny: self.ny,
                nu: self.nu,
            }
            .into());
        }
        Ok(k as usize)
    }
}

/// The state estimate the controller acts on (world NED, body FRD).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t: f64,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    /// Body → world (MAVLink's NED → body quaternion).
    pub attitude: UnitQuaternion<f64>,
    pub body_rate: Vector3<f64>,
    pub arm: f64,
    pub arm_rate: f64,
}

impl Estimate {
    pub fn is_finite(&self) -> bool {
        self.pos
            .iter()
            .chain(self.vel.iter())
            .chain(self.body_rate.iter())
            .all(|v| v.is_finite())
            && self.attitude.coords.iter().all(|v| v.is_finite())
            && self.arm.is_finite()
            && self.arm_rate.is_finite()
            && self.t.is_finite()
    }
}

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
    fn bound_move(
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

    fn empty() -> Self {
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

/// Which loop's QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loop {
    Position,
    Attitude,
}

/// Feed-forward at one instant.
#[derive(Debug, Clone, Copy)]
struct Feedforward {
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    roll: f64,
    pitch: f64,
    yaw: f64,
    thrust: f64,
    torque: Vector3<f64>,
    body_rate: Vector3<f64>,
    ok: bool,
}

/// The dual-loop controller.
#[derive(Debug, Clone)]
pub struct Controller {
    vehicle: Vehicle,
    cfg: ControlConfig,
    servo: ArmServo,
    steps_per_position: usize,
    dt_att: f64,
    dt_pos: f64,
    pos_mpc: AugmentedMpc,
    att_mpc: AugmentedMpc,
    calls: u64,
    // Position loop memory.
    pos_x_prev: Option<[f64; 9]>,
    /// The lag state s of the position model, advanced with the corrections
    /// applied (an open-loop actuator model, no noisy differencing).
    pos_lag_state: [f64; 3],
    pos_lag_decay: [f64; 3],
    pos_correction: [f64; 3],
    pos_applied: [f64; 3],
    pos_diag: LoopDiagnostics,
    pos_solve_time: f64,
    // Attitude loop memory.
    att_x_prev: Option<[f64; 9]>,
    /// Achieved angular acceleration of the attitude model's lag state.
    att_lag_state: [f64; 3],
    att_correction: [f64; 3],
    att_applied: [f64; 3],
    att_solve_time: f64,
    servo_prev: Option<f64>,
    pos_filter: Option<MedianFilter<3>>,
    att_filter: Option<MedianFilter<3>>,
    fallbacks: [u64; 2],
    last_output: Option<ControlOutput>,
    /// `feedforward_lead_s` resolved for the mode: roll/pitch, thrust.
    ff_lead: [f64; 2],
    /// `measured_lag_state` resolved for the mode.
    measured_lag: bool,
    /// Plan clock of the current step (on time unless a governor scales it).
    clock: PlanClock,
    observer: Option<DisturbanceObserver>,
    /// The observer's roll, pitch, thrust compensation, held between
    /// position steps; part of the feed-forward.
    pos_comp: [f64; 3],
    /// The thrust headroom in force (`thrust_headroom_tracking` … `thrust_headroom`).
    headroom: f64,
    /// Top of the thrust band attitude priority left on the last step, N.
    priority_top: f64,
}

/// x = [e; ė] ⇒ x_a = [x(k) − x(k−1); e(k)] (seed eq. 27).
///
/// The differences are taken on the measurements as they are. Summed over
/// the steps, the velocity form's law `Δu = −K_Δx·Δx − K_y·y` is the state
/// feedback `u = −K_Δx·x − K_y·Σy`, so measurement noise reaches `u` only
/// through the proportional gain (it is amplified in Δu, not in u). A
/// smoothed Δe (e.g. from the rates) would instead hide position jumps from
/// the proportional path and leave only the integral to recover them.
fn augmented_state<const N: usize, const NA: usize>(x: &[f64; N], prev: &[f64; N]) -> [f64; NA] {
    let mut xa = [0.0; NA];
    for i in 0..N {
        xa[i] = x[i] - prev[i];
    }
    xa[N..N + 3].copy_from_slice(&x[..3]);
    xa
}

/// The position loop's model: per axis a double integrator driven through a
/// first-order lag of the commanded correction. State: error (fwd, right,
/// down), its rate, and the achieved corrections s = (δφ, δθ, δT); inputs:
/// the commanded corrections. `ë_fwd = −g·s_θ`, `ë_right = g·s_φ`,
/// `ë_down = −s_T/m`, `ṡ = (δu − s)/τ`.
fn position_model(v: &Vehicle, lag: [f64; 2]) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let g = v.body.gravity;
    let mut a = DMatrix::zeros(9, 9);
    let mut b = DMatrix::zeros(9, 3);
    let mut c = DMatrix::zeros(3, 9);
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        c[(i, i)] = 1.0;
    }
    a[(4, 6)] = g; // roll right → accelerate right
    a[(3, 7)] = -g; // pitch nose up → accelerate backward
    a[(5, 8)] = -1.0 / v.body.mass; // more thrust → accelerate up (−down)
    let tau = [lag[0], lag[0], lag[1]];
    for j in 0..3 {
        a[(6 + j, 6 + j)] = -1.0 / tau[j];
        b[(6 + j, j)] = 1.0 / tau[j];
    }
    (a, b, c)
}

/// The attitude loop's model: per body axis the rotation error is a double
/// integrator of the achieved angular acceleration s, which follows the
/// commanded torque correction through the motors' first-order lag:
/// `ë = s`, `ṡ = (δτ/I(l) − s)/τ_m`. State (e, ė, s), input δτ; only B
/// depends on the arm length (the LPV part).
fn attitude_model(tau_m: f64) -> (DMatrix<f64>, DMatrix<f64>) {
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

/// `e` with its horizontal part (x, y) scaled to norm ≤ `max` and its z
/// clamped to ±`max`.
fn clamp_error(e: &Vector3<f64>, max: f64) -> Vector3<f64> {
    let h = e.x.hypot(e.y);
    let k = if h > max { max / h } else { 1.0 };
    Vector3::new(e.x * k, e.y * k, e.z.clamp(-max, max))
}

/// log(R) as a rotation vector. Through the quaternion: the matrix route
/// takes acos of a trace that round-off can push past 1 (NaN) for the small
/// errors a tracking loop lives on.
fn vee_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let v = q.scaled_axis();
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        Vector3::zeros()
    }
}

impl Controller {
    /// Build both loops for `vehicle`.
    pub fn new(vehicle: &Vehicle, cfg: ControlConfig) -> Result<Self, ControlError> {
        let k = cfg.validate()?;
        let dt_att = 1.0 / cfg.attitude_rate_hz;
        let dt_pos = k as f64 * dt_att;
        let lag = cfg.attitude_lag_s.unwrap_or(match cfg.mode {
            OutputMode::Direct => [0.04, 0.02],
            OutputMode::Attitude => [0.17, 0.02],
        });
        let ff_lead = cfg.feedforward_lead_s.unwrap_or(match cfg.mode {
            OutputMode::Direct => [0.0, 0.0],
            OutputMode::Attitude => lag,
        });
        let (pa, pb, pc) = position_model(vehicle, lag);
        let (a, c) = attitude_model(vehicle.motor.time_constant);
        let pos_ny = cfg.position_ny.unwrap_or(match cfg.mode {
            OutputMode::Direct => cfg.ny,
            OutputMode::Attitude => 40,
        });
        let measured_lag = cfg
            .measured_lag_state
            .unwrap_or(cfg.mode == OutputMode::Attitude);
        let pos_mpc = AugmentedMpc::new(
            pa,
            &pb,
            pc,
            dt_pos,
            pos_ny,
            cfg.nu,
            &cfg.position_weights.output,
            &cfg.position_weights.moves,
        )?;
        let att_mpc = AugmentedMpc::new(
            a,
            &attitude_input_matrix(vehicle, vehicle.arm.nominal),
            c,
            dt_att,
            cfg.attitude_ny.unwrap_or(cfg.ny),
            cfg.nu,
            &cfg.attitude_weights.output,
            &cfg.attitude_weights.moves,
        )?;
        let filt = cfg.median_filter.map(MedianFilter::<3>::new);
        Ok(Self {
            vehicle: vehicle.clone(),
            servo: ArmServo::new(vehicle),
            steps_per_position: k,
            dt_att,
            dt_pos,
            pos_mpc,
            att_mpc,
            calls: 0,
            pos_x_prev: None,
            pos_lag_state: [0.0; 3],
            pos_lag_decay: [
                (-dt_pos / lag[0]).exp(),
                (-dt_pos / lag[0]).exp(),
                (-dt_pos / lag[1]).exp(),
            ],
            pos_correction: [0.0; 3],
            pos_applied: [0.0; 3],
            pos_diag: LoopDiagnostics::empty(),
            pos_solve_time: 0.0,
            att_x_prev: None,
            att_lag_state: [0.0; 3],
            att_correction: [0.0; 3],
            att_applied: [0.0; 3],
            att_solve_time: 0.0,
            servo_prev: None,
            pos_filter: filt.clone(),
            att_filter: filt,
            fallbacks: [0; 2],
            last_output: None,
            ff_lead,
            measured_lag,
            clock: PlanClock::on_time(0.0),
            observer: cfg.disturbance_observer.map(|o| {
                DisturbanceObserver::new(o, vehicle.body.mass, vehicle.body.gravity, lag[1])
            }),
            pos_comp: [0.0; 3],
            headroom: cfg.thrust_headroom,
            priority_top: f64::INFINITY,
            cfg,
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }

    /// Seconds between attitude steps (the rate `step` must be called at).
    pub fn attitude_period(&self) -> f64 {
        self.dt_att
    }

    /// Seconds between position steps.
    pub fn position_period(&self) -> f64 {
        self.dt_pos
    }

    /// QPs that failed and fell back to the saturated unconstrained move,
    /// `(position, attitude)`.
    pub fn fallback_count(&self) -> (u64, u64) {
        (self.fallbacks[0], self.fallbacks[1])
    }

    /// The loop's MPC (prediction matrices, last problem).
    pub fn mpc(&self, which: Loop) -> &AugmentedMpc {
        match which {
            Loop::Position => &self.pos_mpc,
            Loop::Attitude => &self.att_mpc,
        }
    }

    /// The last QP of a loop in the INTERFACES.md format (`--export-mpc-qp`);
    /// `None` before that loop has run.
    pub fn export_qp(&self, which: Loop) -> Option<crate::qp_json::QpJson> {
        match which {
            Loop::Position if self.pos_x_prev.is_some() => {
                Some(self.pos_mpc.last_qp_json(self.pos_solve_time))
            }
            Loop::Attitude if self.att_x_prev.is_some() => {
                Some(self.att_mpc.last_qp_json(self.att_solve_time))
            }
            _ => None,
        }
    }

    /// The plan's feed-forward at `t`, with roll/pitch and thrust sampled
    /// `ff_lead` ahead (position, velocity and torques stay at `t`).
    fn feedforward(&self, reference: &Trajectory, t: f64) -> Feedforward {
        let mut f = self.feedforward_at(reference, t);
        let [la, lt] = self.ff_lead;
        if la > 0.0 {
            let a = self.feedforward_at(reference, t + la);
            (f.roll, f.pitch) = (a.roll, a.pitch);
        }
        if lt > 0.0 {
            f.thrust = self.feedforward_at(reference, t + lt).thrust;
        }
        f
    }

    /// The reference's flat output at plan-time-base instant `t` of the
    /// current step's horizon, through the step's plan clock (`t` is the
    /// clock's τ plus flight seconds ahead).
    fn flat_at(&self, reference: &Trajectory, t: f64) -> morphlink_vehicle::FlatOutput {
        if self.clock.is_on_time() {
            return reference.flat_output(t);
        }
        self.clock.flat_output(reference, t - self.clock.tau)
    }

    fn feedforward_at(&self, reference: &Trajectory, t: f64) -> Feedforward {
        let flat = self.flat_at(reference, t);
        match FlatState::from_flat(&self.vehicle, &flat) {
            Ok(s) => Feedforward {
                pos: flat.pos[0],
                vel: flat.pos[1],
                roll: s.roll,
                pitch: s.pitch,
                yaw: s.yaw,
                thrust: s.thrust,
                torque: s.torque,
                body_rate: s.body_rate,
                ok: true,
            },
            Err(_) => Feedforward {
                pos: flat.pos[0],
                vel: flat.pos[1],
                roll: 0.0,
                pitch: 0.0,
                yaw: reference.yaw,
                thrust: self.vehicle.hover_thrust(),
                torque: Vector3::zeros(),
                body_rate: Vector3::zeros(),
                ok: false,
            },
        }
    }

    /// The thrust range the position loop may use (motor range less the
    /// headroom in force).
    pub fn thrust_bounds(&self) -> (f64, f64) {
        let (lo, hi) = self.vehicle.thrust_range();
        let h = self.headroom * (hi - lo);
        (lo + h, hi - h)
    }

    /// The tilt at which the thrust the vehicle may use now (the bound, or
    /// the band attitude priority leaves) still carries its weight (as the
    /// observer sees it): tilting further while the thrust is held for the
    /// attitude trades height for speed, and a large sideways burst then
    /// sank the vehicle into the ground. Never below a fifth of `tilt_max`.
    fn tilt_limit(&self) -> f64 {
        let tilt_max = self.vehicle.limits.tilt_max;
        let top = self.thrust_bounds().1.min(self.priority_top);
        let weight = self.vehicle.weight() + self.pos_comp[2].max(0.0);
        let c = (weight / top).clamp(0.0, 1.0);
        c.acos().clamp(0.2 * tilt_max, tilt_max)
    }

    fn position_limits(&self) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let l = &self.vehicle.limits;
        let tilt = self.tilt_limit();
        let (tmin, tmax) = self.thrust_bounds();
        let mut dtilt = l.tilt_step_fraction * l.tilt_max;
        if let Some(r) = self.cfg.tilt_rate_max {
            dtilt = dtilt.min(r * self.dt_pos);
        }
        let dthrust = l.thrust_step_fraction_mg * self.vehicle.weight();
        // A tilt bound that shrank below what is flown closes in at the
        // move bound, so the QP stays feasible.
        let t: [f64; 2] = std::array::from_fn(|r| tilt.max(self.pos_applied[r].abs() - dtilt));
        (
            [-t[0], -t[1], tmin],
            [t[0], t[1], tmax],
            [dtilt, dtilt, dthrust],
        )
    }

    /// Run the position loop at time `t`.
    fn position_step(&mut self, est: &Estimate, reference: &Trajectory, t: f64, ff0: &Feedforward) {
        let nu = self.cfg.nu;
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), ff0.yaw);
        let e_true = rz.inverse() * (est.pos - ff0.pos);
        let e = match self.cfg.position_error_max {
            Some(m) => clamp_error(&e_true, m),
            None => e_true,
        };
        let ed = rz.inverse() * (est.vel - ff0.vel);
        let first = self.pos_x_prev.is_none();
        self.headroom = match self.cfg.thrust_headroom_tracking {
            Some(h) => {
                let w = ((e_true.norm() - 0.05) / 0.15).clamp(0.0, 1.0);
                h + (self.cfg.thrust_headroom - h) * w
            }
            None => self.cfg.thrust_headroom,
        };
        self.pos_comp = self.observe(est, reference, t, ff0);
        let comp = self.pos_comp;
        let ffu = |f: &Feedforward| [f.roll + comp[0], f.pitch + comp[1], f.thrust + comp[2]];
        if first {
            // Start as if the feed-forward had been flying: no correction yet.
            self.pos_applied = ffu(ff0);
            self.pos_correction = [0.0; 3];
            self.pos_lag_state = [0.0; 3];
        } else {
            // s(k) from s(k−1) and the correction held since (exact ZOH).
            for j in 0..3 {
                let a = self.pos_lag_decay[j];
                self.pos_lag_state[j] =
                    a * self.pos_lag_state[j] + (1.0 - a) * self.pos_correction[j];
            }
        }
        let mut sl = self.pos_lag_state;
        if self.measured_lag {
            // The model's achieved tilt is relative to the plan's attitude
            // now (not the lead sampled one).
            let now = self.feedforward_at(reference, t);
            let r = est.attitude.to_rotation_matrix().into_inner();
            let (roll, pitch, _) = frames::euler_from_rotation(&r);
            sl[0] = frames::wrap_pi(roll - now.roll - comp[0]);
            sl[1] = frames::wrap_pi(pitch - now.pitch - comp[1]);
        }
        let x = [e.x, e.y, e.z, ed.x, ed.y, ed.z, sl[0], sl[1], sl[2]];
        let prev = self.pos_x_prev.unwrap_or(x);
        let xa: [f64; 12] = augmented_state(&x, &prev);
        let (lo, hi, dmax) = self.position_limits();
        let mut bounds = MoveBounds {
            u_min: DMatrix::zeros(nu, 3),
            u_max: DMatrix::zeros(nu, 3),
            du_min: DMatrix::zeros(nu, 3),
            du_max: DMatrix::zeros(nu, 3),
        };
        // The feed-forward the correction is added to, one per move; its own
        // change eats into the move bounds.
        let mut prev_ff: [f64; 3] =
            std::array::from_fn(|r| self.pos_applied[r] - self.pos_correction[r]);
        for i in 0..nu {
            let f = if i == 0 {
                *ff0
            } else {
                self.feedforward(reference, t + i as f64 * self.dt_pos)
            };
            let u = ffu(&f);
            for r in 0..3 {
                bounds.u_min[(i, r)] = lo[r] - u[r];
                bounds.u_max[(i, r)] = hi[r] - u[r];
                let dff = u[r] - prev_ff[r];
                bounds.du_min[(i, r)] = -dmax[r] - dff;
                bounds.du_max[(i, r)] = dmax[r] - dff;
            }
            prev_ff = u;
        }
        let start = Instant::now();
        let step = self.pos_mpc.solve(&xa, None, &self.pos_correction, &bounds);
        let solve_time = start.elapsed().as_secs_f64();
        if step.fallback {
            self.fallbacks[0] += 1;
        }
        let u_ff = ffu(ff0);
        let mut u: [f64; 3] =
            std::array::from_fn(|r| u_ff[r] + self.pos_correction[r] + step.du[r]);
        if let Some(f) = self.pos_filter.as_mut() {
            u = f.apply(u);
        }
        // What is applied respects the bounds on the totals, whatever the
        // filter or a fallback produced (the physical bound wins).
        self.pos_diag = LoopDiagnostics::bound_move(
            &mut u,
            &self.pos_applied,
            (lo, hi, dmax),
            first,
            &step,
            solve_time,
        );
        self.pos_solve_time = solve_time;
        self.pos_applied = u;
        self.pos_correction = std::array::from_fn(|r| u[r] - u_ff[r]);
        self.pos_x_prev = Some(x);
    }

    /// Attitude target at this instant: feed-forward plus the held correction,
    /// tilt clamped to the bound.
    fn target(&self, ff: &Feedforward) -> (f64, f64, f64, f64) {
        let tilt = self.vehicle.limits.tilt_max;
        let (tmin, tmax) = self.thrust_bounds();
        let c: [f64; 3] = std::array::from_fn(|k| self.pos_correction[k] + self.pos_comp[k]);
        (
            (ff.roll + c[0]).clamp(-tilt, tilt),
            (ff.pitch + c[1]).clamp(-tilt, tilt),
            ff.yaw,
            (ff.thrust + c[2]).clamp(tmin, tmax),
        )
    }

    /// Advance the disturbance observer over the last position period with
    /// the thrust really commanded then; its compensation at heading `yaw`
    /// (zero without an observer).
    fn observe(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        t: f64,
        ff0: &Feedforward,
    ) -> [f64; 3] {
        if self.observer.is_none() {
            return [0.0; 3];
        }
        let thrust = self
            .last_output
            .map_or_else(|| self.vehicle.hover_thrust(), |o| o.thrust);
        // Flown relative to the plan now (not the lead-sampled one).
        let now = self.feedforward_at(reference, t);
        let r = est.attitude.to_rotation_matrix().into_inner();
        let (roll, pitch, _) = frames::euler_from_rotation(&r);
        let flown = [
            frames::wrap_pi(roll - now.roll),
            frames::wrap_pi(pitch - now.pitch),
            thrust - now.thrust,
        ];
        let dt = self.dt_pos;
        let o = self.observer.as_mut().expect("checked above");
        o.update(dt, &(est.vel - ff0.vel), flown, ff0.yaw);
        o.compensation(ff0.yaw)
    }

    /// The position disturbance observer's estimate, NED m/s² (`None`
    /// without one).
    pub fn disturbance_estimate(&self) -> Option<Vector3<f64>> {
        self.observer.as_ref().map(DisturbanceObserver::estimate)
    }

    /// Run the attitude loop; returns the total torque.
    fn attitude_step(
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
        let mut bounds = MoveBounds {
            u_min: DMatrix::zeros(nu, 3),
            u_max: DMatrix::zeros(nu, 3),
            du_min: DMatrix::zeros(nu, 3),
            du_max: DMatrix::zeros(nu, 3),
        };
        let mut prev_ff: [f64; 3] =
            std::array::from_fn(|k| self.att_applied[k] - self.att_correction[k]);
        for i in 0..nu {
            let tau = if i == 0 {
                ff0.torque
            } else {
                self.feedforward(reference, t + i as f64 * self.dt_att)
                    .torque
            };
            for k in 0..3 {
                bounds.u_min[(i, k)] = lo[k] - tau[k];
                bounds.u_max[(i, k)] = hi[k] - tau[k];
                let dff = tau[k] - prev_ff[k];
                bounds.du_min[(i, k)] = -dmax[k] - dff;
                bounds.du_max[(i, k)] = dmax[k] - dff;
            }
            prev_ff = tau.into();
        }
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

    /// One controller step at time `t` (plan time base). Call at the attitude
    /// rate; the position loop runs on every `attitude_rate/position_rate`-th
    /// call, starting with the first.
    pub fn step(&mut self, est: &Estimate, reference: &Trajectory, t: f64) -> ControlOutput {
        self.step_governed(est, reference, &PlanClock::on_time(t))
    }

    /// [`Controller::step`] along the reference flown at a scaled plan
    /// clock (a [`ReferenceGovernor`]'s): the reference is p(τ(t)) and every
    /// feed-forward derivative follows the chain rule, so a slowed or held
    /// reference asks for the velocity and acceleration it really has.
    pub fn step_governed(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        clock: &PlanClock,
    ) -> ControlOutput {
        let t = clock.tau;
        if !est.is_finite() || !t.is_finite() || !clock.rate.is_finite() || !clock.accel.is_finite()
        {
            // Hold what was commanded last (or hover at the nominal arm).
            let mut out = self.last_output.unwrap_or_else(|| self.hover_output());
            out.diagnostics.bad_estimate = true;
            out.diagnostics.position_updated = false;
            self.fallbacks[0] += 1;
            self.last_output = Some(out);
            return out;
        }
        self.clock = *clock;
        let ff = self.feedforward(reference, t);
        let position_updated = self.calls % self.steps_per_position as u64 == 0;
        if position_updated {
            self.position_step(est, reference, t, &ff);
        }
        self.calls += 1;
        let (roll, pitch, yaw, thrust) = self.target(&ff);
        let r_target = frames::rotation_from_euler(roll, pitch, yaw);
        let r_est = est.attitude.to_rotation_matrix().into_inner();
        let attitude_error = vee_log(&(r_target.transpose() * r_est)).norm();
        let thrust = match self.cfg.mode {
            OutputMode::Direct => {
                let rate_error = (est.body_rate - ff.body_rate).norm();
                let (t, top) = self.attitude_priority_thrust(attitude_error, rate_error, thrust);
                self.priority_top = top;
                self.torque_feasible_thrust(est, t)
            }
            OutputMode::Attitude => thrust,
        };
        let l = est.arm.clamp(self.vehicle.arm.min, self.vehicle.arm.max);
        let (torque, att_diag) = match self.cfg.mode {
            OutputMode::Direct => {
                let (tau, d) = self.attitude_step(est, reference, t, &ff, &r_target, thrust);
                (tau, Some(d))
            }
            OutputMode::Attitude => (ff.torque, None),
        };
        let alloc = self
            .vehicle
            .effectiveness(l)
            .allocate(&Vector4::new(thrust, torque.x, torque.y, torque.z));
        let (wmin, wmax) = self.vehicle.speed_range();
        let motor_speed: [f64; 4] = std::array::from_fn(|i| alloc.w2[i].sqrt().clamp(wmin, wmax));
        // Arm: the servo inverse of the plan's l, l̇, l̈, then the slew limit.
        let flat_arm = self.flat_at(reference, t).arm;
        let cmd = self
            .servo
            .command(flat_arm[0], flat_arm[1], flat_arm[2])
            .angle;
        let prev = self
            .servo_prev
            .unwrap_or_else(|| self.servo.static_angle(l));
        let servo_angle = self.servo.slew(prev, cmd, self.dt_att);
        self.servo_prev = Some(servo_angle);
        let out = ControlOutput {
            attitude_target: frames::quaternion_from_rotation(&r_target),
            thrust,
            torque,
            motor_speed,
            servo_angle,
            diagnostics: StepDiagnostics {
                position_updated,
                position: self.pos_diag,
                attitude: att_diag,
                feedforward_ok: ff.ok,
                reference_rpy: [ff.roll, ff.pitch, ff.yaw],
                target_rpy: [roll, pitch, yaw],
                attitude_error,
                allocation_clipped: alloc.thrust_clipped || alloc.tilt_clipped || alloc.yaw_clipped,
                bad_estimate: false,
            },
        };
        self.last_output = Some(out);
        out
    }

    /// The thrust closest to `want` at which the torques in flight can still
    /// be brought inside the torque bounds `torque_limits(T)` within one Δτ
    /// move (`torque_step_fraction`). The bounds shrink toward either end of
    /// the thrust range; a large thrust step (a burst) could otherwise pull
    /// them in faster than Δτ may follow, and the torque would have to jump.
    fn torque_feasible_thrust(&self, est: &Estimate, want: f64) -> f64 {
        let Some(prev) = self.last_output.map(|o| o.thrust) else {
            return want;
        };
        let l = est.arm.clamp(self.vehicle.arm.min, self.vehicle.arm.max);
        let eff = self.vehicle.effectiveness(l);
        let grow = 1.0 + self.cfg.torque_step_fraction;
        let ok = |t: f64| {
            let lim = eff.torque_limits(t);
            (0..3).all(|k| lim[k] * grow >= self.att_applied[k].abs() - 1e-12)
        };
        if ok(want) || !ok(prev) {
            return want;
        }
        let (mut good, mut bad) = (prev, want);
        for _ in 0..40 {
            let mid = 0.5 * (good + bad);
            if ok(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        good
    }

    /// Attitude priority (PX4's airmode idea, as a thrust band): the torque
    /// bounds `torque_limits(T)` are a tent in T, largest mid-range, so
    /// collective thrust near either end of its range leaves the attitude
    /// loop too little torque to brake a large rotation (a burst with the
    /// short arm: ±0.10 N·m at the thrust bound, a tumble). When the
    /// attitude is far off its target (rotation error plus 0.1 s of
    /// body-rate error, from 0.05 rad up to 0.2 rad), the thrust band is
    /// narrowed about mid-range so the torque bounds grow from the
    /// headroom's to `attitude_priority` of their mid-range value; the
    /// position loop's thrust waits until the attitude is back.
    /// Returns the thrust and the band's top.
    fn attitude_priority_thrust(
        &self,
        attitude_error: f64,
        rate_error: f64,
        want: f64,
    ) -> (f64, f64) {
        let Some(keep) = self.cfg.attitude_priority else {
            return (want, f64::INFINITY);
        };
        let (lo, hi) = self.vehicle.thrust_range();
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let base = 2.0 * self.headroom;
        let e = attitude_error + 0.1 * rate_error;
        let w = ((e - 0.05) / 0.15).clamp(0.0, 1.0);
        let reserve = base + (keep - base).max(0.0) * w;
        let band = (1.0 - reserve) * half;
        (want.clamp(mid - band, mid + band), mid + band)
    }

    fn hover_output(&self) -> ControlOutput {
        let w = self.vehicle.hover_speed();
        ControlOutput {
            attitude_target: UnitQuaternion::identity(),
            thrust: self.vehicle.hover_thrust(),
            torque: Vector3::zeros(),
            motor_speed: [w; 4],
            servo_angle: self.servo.static_angle(self.vehicle.arm.nominal),
            diagnostics: StepDiagnostics {
                position_updated: false,
                position: self.pos_diag,
                attitude: None,
                feedforward_ok: false,
                reference_rpy: [0.0; 3],
                target_rpy: [0.0; 3],
                attitude_error: 0.0,
                allocation_clipped: false,
                bad_estimate: true,
            },
        }
    }
}

#[cfg(test)]
mod tests;
