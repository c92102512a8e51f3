//! What the controller is told: its output mode, the MPC weights of each
//! loop, and every setting with its tuned default.

use super::ObserverConfig;
use serde::{Deserialize, Serialize};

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
    /// Prediction horizon (steps) of the attitude loop's roll and pitch.
    /// `None` (default): `ny` (80 ms at 250 Hz). Longer (40) also damps the
    /// yaw mode but slows the recovery from large sideways bursts (a 0.3 m
    /// one at 3 s back in 3.5 s or more); `yaw_ny` does that for yaw alone.
    pub attitude_ny: Option<usize>,
    /// Prediction horizon (steps) of the attitude loop's yaw axis (the
    /// three axes are decoupled, so the attitude MPC predicts the longer of
    /// the two horizons and weights each axis over its own). `None`: the
    /// roll/pitch horizon. Why 40 (issue 10 item 6, docs/benchmarks.md):
    /// yaw has a tenth of the roll axes' authority (±0.095 N·m from the
    /// props' drag against 0.56 N·m, on an inertia that grows with 4·m·l²),
    /// so in 80 ms a torque move barely shows in the predicted yaw error and
    /// the MPC's unconstrained gain is all proportional and integral with
    /// almost no rate damping: the linear yaw loop has a pole at 4.1 Hz with
    /// ζ = −0.02 at full arm (5.3 Hz, ζ = 0.23 at l = 0.11), which the
    /// sensor noise rings (the tone in yaw, motor jitter up to 1.4 % of
    /// range). 160 ms puts it at 2.3 Hz, ζ = 0.65 (2.5 Hz, 0.63 at 0.11).
    pub yaw_ny: Option<usize>,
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
    /// `Attitude` mode: the FC attitude loop the position model assumes for
    /// roll and pitch, `[k_a, k_r]`: attitude P (rate setpoint per rad of
    /// error, 1/s) and rate P (angular acceleration per rad/s of rate error,
    /// 1/s), PX4's cascade. The tilt then follows `s̈ = k_a·k_r·(δu − s) −
    /// k_r·ṡ` in the model, and the measured tilt rate joins its state.
    /// `None`: the first-order lag of `attitude_lag_s` (in Direct mode
    /// always: this crate's own loop).
    ///
    /// Why (issue 10): the position loop feeds the measured tilt back
    /// (`measured_lag_state`), a loop through the FC. The first-order model
    /// has the FC's low-frequency lag (1/k_a = 0.17 s) but not its phase
    /// above ~1 Hz (at 3 Hz the FC lags 136°, the model 73°), and its gain
    /// on the measured tilt left that loop at ζ = 0.03 at 3 Hz on the nominal
    /// vehicle and unstable (ζ = −0.10) with motors twice as slow: a ±0.2 rad
    /// limit cycle, 0.15–0.28 m off on the paper mission. With the cascade
    /// in the model: ζ = 0.48 nominal, 0.17 at motor lag ×2, stable up to
    /// ×3 (`control::tests`, docs/reliability.md). The motors' own lag is
    /// left out on purpose: it is what varies between airframes. Default
    /// `[6, 18]`, the SITL FC's roll/pitch gains (`morphlink_sim::AttitudeGains`).
    pub fc_loop: Option<[f64; 2]>,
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
    /// Disturbance observer of the position loop ([`observer`](super::observer)): a constant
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
    /// anti-windup: it sums the clamped error. `None`: unclamped. It only
    /// works with `position_jump_m` (see the default).
    ///
    /// The value is for the `ny`-step horizon; a position loop with a
    /// longer one (`position_ny`, 40 in Attitude mode) clamps at
    /// `position_error_max · position_ny / ny`. The clamp bounds the
    /// closing speed only through the horizon: the MPC plans to close the
    /// clamped error within it, so the speed it builds is about the error
    /// over the horizon, and the same 0.3 m over the 0.8 s horizon closed
    /// half as fast (issue 10: 1.0 m sideways bursts in Attitude mode took
    /// 2.9–3.3 s to settle, Direct 2.1–2.2 s). Scaled, both modes close at
    /// the same ≈ 0.75 m/s, which the tilt limit brakes in either.
    pub position_error_max: Option<f64>,
    /// Position change (m per position step beyond what the velocity
    /// explains; horizontal norm, vertical) beyond which the position
    /// loop's increments leave it out (`Controller::explain_jumps`). After a burst
    /// the estimate moves a tenth of the jump every step (the estimator's
    /// 0.2 s time constant) with no velocity, and the velocity-form MPC
    /// read that as a phantom velocity of up to 5 m/s that it braked with
    /// full tilt, building up the real speed that then swung through the
    /// plan. `None`: off.
    pub position_jump_m: Option<f64>,
    /// Direct mode: the position MPC's thrust correction accelerates the
    /// vehicle along the plan's thrust axis, `−δT·(cφ·sθ, −sφ, cφ·cθ)/m`
    /// (heading frame, the plan's roll φ and pitch θ; the thrust column of
    /// the observer's [`ObserverModel::Plan`](super::ObserverModel::Plan)
    /// Jacobian), instead of straight up; the model is rebuilt every
    /// position step. The tilt columns stay hover's `g`. Ignored in
    /// Attitude mode.
    ///
    /// Why (issue 10): after a 0.7 m sideways burst at the corridor
    /// entrance (plan at 0.42 rad) the vehicle sinks 0.44 m while attitude
    /// priority holds the thrust; the vertical recovery's ±4–5 N thrust
    /// swing, on a plan still pitched 0.05–0.07 rad, pushed x by ±0.018 m
    /// the small-angle model could not foresee, and Direct settled 0 of 20
    /// within 3 s (3.04 s). With the thrust's horizontal share in the model
    /// the MPC tilts against it as it commands it: 20 of 20. The tilt
    /// columns at the plan (`T/m` for `g`, and the tilt's vertical share)
    /// were tried and dropped: with the thrust pinned (mass +15 %) the
    /// model then trades lateral error for height by un-tilting (xy
    /// 0.0108 m against 0.0035; docs/reliability.md).
    pub position_thrust_axis: bool,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            position_rate_hz: 50.0,
            attitude_rate_hz: 250.0,
            ny: 20,
            attitude_ny: None,
            yaw_ny: Some(40),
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
            fc_loop: Some([6.0, 18.0]),
            feedforward_lead_s: None,
            position_ny: None,
            measured_lag_state: None,
            tilt_rate_max: Some(3.0),
            // Issue 10 sweep (docs/benchmarks.md): 0 tumbles where the
            // headroom alone tumbled 48 of 120 Direct flights.
            attitude_priority: Some(0.7),
            disturbance_observer: Some(ObserverConfig::default()),
            // With the jumps left out of the increments (next), 0.3 m ends
            // the 20 s swing of a 0.6–1.0 m sideways burst at 3 s: settled
            // in 2.0–2.3 s, no governor delay (docs/benchmarks.md). Alone,
            // the clamp made the swing worse (the phantom velocity stayed).
            position_error_max: Some(0.3),
            position_jump_m: Some(0.01),
            position_thrust_axis: true,
        }
    }
}
