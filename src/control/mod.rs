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
//!   `Attitude` mode (`measured_lag_state`). A step's position change
//!   that the velocity does not explain (a burst, the estimator pulling
//!   toward one) is left out of the increments (`position_jump_m`), and the
//!   error the loop acts on is clamped (`position_error_max`): the velocity
//!   form would read the one as a phantom velocity, and the 0.4 s horizon
//!   cannot brake the speed the other asks for.
//! - **`Attitude` mode** hands the target and thrust to an FC attitude
//!   controller that follows with ~0.17 s of lag and is blind to the plan:
//!   the feed-forward roll/pitch is sampled that far ahead
//!   (`feedforward_lead_s`) and the position horizon is 0.8 s
//!   (`position_ny`); with the 0.4 s one a 5 cm hover offset diverges.
//!   The tilt follows the FC's attitude-P / rate-P cascade in the model
//!   (`fc_loop`), not a first-order lag, with the measured tilt rate in
//!   the state and the rate gain the FC really gets at the arm length
//!   (a schedule of models over the arm's range): the feedback of the
//!   measured tilt closes a loop through the FC that the first-order
//!   model left nearly undamped (unstable with slower motors). The error
//!   clamp scales with the longer horizon (`position_error_max`).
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
//! keeps ny = 20 covering 80 ms, the motor-plus-attitude settling time of
//! roll and pitch; yaw, with a tenth of their torque, is weighted over 40
//! steps (`yaw_ny`: on 20 its loop had an undamped 4 Hz pole). At
//! 50 Hz the position horizon ny = 20 spans 0.4 s, a little over one
//! closed-loop time constant of the ~3 rad/s position loop. The position loop
//! has to run at an integer fraction of the attitude rate.

mod attitude;
mod config;
mod controller;
mod estimate;
pub mod estimator;
mod feedforward;
pub mod governor;
pub mod median;
pub mod mpc;
pub mod observer;
mod output;
pub mod pilot;
mod position;
pub mod qp;
mod thrust;
mod validate;

pub use attitude::attitude_input_matrix;
pub use config::{ControlConfig, LoopWeights, OutputMode};
pub use controller::{Controller, Loop};
pub use estimate::Estimate;
pub use governor::{GovernorConfig, GovernorError, PlanClock, ReferenceGovernor};
pub use observer::{DisturbanceObserver, ObserverConfig, ObserverModel};
pub use output::{ControlOutput, LoopDiagnostics, StepDiagnostics};
pub use validate::ControlError;

#[cfg(test)]
mod tests;
