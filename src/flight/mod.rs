//! The closed loop in one process: the [`Controller`] flying the SITL plant
//! (`morphlink_sim::Plant`) along a [`Trajectory`], faster than real time.
//!
//! The plant steps at its own fixed step (1 ms by default); the controller
//! runs at its attitude rate on the plant's *measured* state (with the
//! configured measurement noise) and its commands are held between its
//! steps. In `Attitude` mode the flight controller's own, fixed-arm
//! `morphlink_sim::AttitudeController` turns the position loop's attitude
//! target and thrust into motor speeds at every plant step, as a real FC's
//! rate loop would.
//!
//! Every error and clearance in the [`FlightSummary`] is measured on the
//! TRUE state, not the noisy one the controller sees.

pub mod burst;
pub mod outcome;
pub mod settling;

use crate::control::estimator::Complementary;
use crate::control::{
    ControlConfig, ControlError, ControlOutput, Controller, Estimate, GovernorConfig,
    GovernorError, OutputMode, PlanClock, ReferenceGovernor,
};
use crate::mission::Corridor;
use crate::planner::trajectory::Trajectory;
use morphlink_sim::{
    ActuatorCommand, AttitudeController, AttitudeGains, DisturbanceConfig, Plant, PlantConfig,
    PlantError, PlantState, Touchdown,
};
use morphlink_vehicle::{frames, FlatState, Vehicle};
use nalgebra::Vector3;
use outcome::{Failure, OutcomeMonitor};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::time::Instant;

/// One planned leg with a corridor, for the clearance report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorridorLeg {
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    pub corridor: Corridor,
    pub t_start: f64,
    pub t_end: f64,
}

impl CorridorLeg {
    /// The legs of `plan` that have a corridor.
    pub fn of_plan(plan: &crate::planner::Plan) -> Vec<CorridorLeg> {
        plan.legs
            .iter()
            .filter_map(|l| {
                l.corridor.map(|corridor| CorridorLeg {
                    from: l.from,
                    to: l.to,
                    corridor,
                    t_start: l.t_start,
                    t_end: l.t_end,
                })
            })
            .collect()
    }
}

/// How to fly.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightConfig {
    /// Controller settings; `control.mode` picks direct or attitude output.
    pub control: ControlConfig,
    /// Seed of the plant's random draws (overrides `plant.seed`).
    pub seed: u64,
    /// Noise amplitude (the seed's 0.01·rand(1)); `noise_model` says where
    /// it goes (overrides that model's `plant.*.amplitude`; zero-mean or
    /// one-sided is the plant config's `centered`, zero-mean by default).
    pub noise: f64,
    /// Where the noise acts: on the true state (default) or on what the
    /// vehicle reports.
    pub noise_model: NoiseModel,
    /// Position burst (seed §4.3; overrides `plant.disturbance` when set).
    pub disturbance: Option<DisturbanceConfig>,
    /// Everything else about the plant.
    pub plant: PlantConfig,
    /// The vehicle the plant flies, when it is not the one the controller
    /// models (model error: a perturbed mass, inertia, thrust coefficient,
    /// servo, arm sensor). `None`: the controller's own.
    pub plant_vehicle: Option<Vehicle>,
    /// Gains of the FC's attitude controller (`Attitude` mode only).
    pub fc_gains: AttitudeGains,
    /// Corridor legs for the clearance report (empty: no report).
    pub legs: Vec<CorridorLeg>,
    /// Seconds flown after the plan's end (holding its last point).
    pub extra_time: f64,
    /// Reference governor ([`ReferenceGovernor`]): holds the plan's clock
    /// before a corridor entrance (of `legs`) while the tracking error is
    /// large. `None`: the plan is flown on time whatever happens.
    pub governor: Option<GovernorConfig>,
    /// Flight seconds the governor may add to the plan before the flight
    /// is stopped as not completed.
    pub max_delay_s: f64,
    /// Time constant (s) of the state estimator between the plant's noisy
    /// measurements and the controller, as a flight controller's EKF sits
    /// there: a complementary filter that integrates the (noise-free) body
    /// rates and velocity at every plant step and pulls the result toward
    /// the measured attitude and position with this time constant. It
    /// averages the noise out but keeps its mean (zero by default; the
    /// one-sided reading's 0.005 rad stays). `None`: the raw measurements go
    /// to the controller.
    pub estimator_time_constant: Option<f64>,
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            control: ControlConfig::default(),
            seed: 0,
            noise: 0.01,
            noise_model: NoiseModel::default(),
            disturbance: None,
            plant: PlantConfig::default(),
            plant_vehicle: None,
            fc_gains: AttitudeGains::default(),
            legs: Vec::new(),
            extra_time: 0.5,
            governor: Some(GovernorConfig::default()),
            max_delay_s: 20.0,
            estimator_time_constant: Some(0.2),
        }
    }
}

/// Where the seed's "0.01×rand(1) added to the morphing quadrotor" acts.
///
/// The seed (§4.2.1) adds the noise "to the morphing quadrotor" and calls it
/// a disturbance, but its simulation has a single state that its controller
/// feeds back and its figures plot; read literally as process noise
/// (`State`) the seed's one-sided amplitude at the control rate is a
/// 1.25 m/s and 1.25 rad/s drift on every axis and the flight diverges
/// (`examples/control_noise_models.rs`, docs/benchmarks.md), which the
/// seed's own 0.02 m / 0.006 rad results rule out. Its figures fit a noise
/// that does not accumulate in the dynamics: `Measurement`, the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseModel {
    /// Noise on what the vehicle reports (`plant.measurement_noise`):
    /// position and attitude. Zero-mean by default; one-sided
    /// (`centered = false`), its 0.005 mean is a sensor bias
    /// the loop cannot see, so it stays in the TRUE attitude error
    /// ([`FlightSummary::max_attitude_error_rad`]); on the reported state
    /// ([`FlightSummary::max_attitude_error_reported_rad`]) the integrator
    /// centres it.
    #[default]
    Measurement,
    /// Process noise (`plant.state_noise`): the true position and attitude
    /// are displaced every `plant.state_noise.interval` (default 4 ms, the
    /// default attitude period) and the vehicle flies on from there; the
    /// controller sees the truth.
    State,
}

/// Why a flight could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlightError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error(transparent)]
    Governor(#[from] GovernorError),
    #[error("max_delay_s must be finite and ≥ 0 (got {0})")]
    MaxDelay(f64),
    #[error("the trajectory has no segments")]
    EmptyTrajectory,
    #[error("extra_time must be finite and ≥ 0 (got {0})")]
    ExtraTime(f64),
    #[error("estimator time constant must be finite and > 0 (got {0})")]
    Estimator(f64),
    #[error("noise amplitude must be finite and ≥ 0 (got {0})")]
    Noise(f64),
    #[error(
        "the attitude period {attitude_s} s must be a whole number of plant steps of {plant_s} s"
    )]
    StepRatio { attitude_s: f64, plant_s: f64 },
    #[error(
        "disturbance `{0}` is not AMP@T[:DIR] (metres @ seconds, DIR up, side or n,e,d; e.g. 0.1@3, 0.3@3:side)"
    )]
    DisturbanceSpec(String),
    #[error("a `side` burst needs the plan it is across")]
    DisturbanceNeedsPlan,
}

/// Parse the CLI's `--disturbance AMP@T[:DIR]` for a burst whose direction
/// does not depend on the plan (`up`, the default, or `n,e,d`): see
/// [`burst::BurstSpec`]. The seed's Fig. 8 shows the burst in z: x/y stay
/// steady while z overshoots and recovers.
pub fn parse_disturbance(spec: &str) -> Result<DisturbanceConfig, FlightError> {
    burst::resolve(spec, None)
}

/// [`parse_disturbance`] for a flight of `trajectory`: `side` is across
/// the leg flown at T.
pub fn parse_disturbance_along(
    spec: &str,
    trajectory: &Trajectory,
) -> Result<DisturbanceConfig, FlightError> {
    burst::resolve(spec, Some(trajectory))
}

/// One control step of the log (true state, reference, commands, QP).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlightRow {
    /// Flight time in the plan's time base (plant time + plan start).
    pub t: f64,
    /// Plan time τ flown at this step (= `t` unless the governor held it).
    pub plan_t: f64,
    /// τ̇ of the governor's clock (1 on time).
    pub plan_rate: f64,
    /// True state: x, y, z, vx, vy, vz, roll, pitch, yaw, arm.
    pub state: [f64; 10],
    /// Plan: the same ten, attitude from the flatness map.
    pub reference: [f64; 10],
    /// Attitude target flown (plan + position correction), roll, pitch, yaw.
    pub target_rpy: [f64; 3],
    /// Attitude as the vehicle reports it (true + measurement noise).
    pub reported_rpy: [f64; 3],
    /// Position loop totals φ, θ, T and their moves.
    pub u_pos: [f64; 3],
    pub du_pos: [f64; 3],
    pub u_pos_min: [f64; 3],
    pub u_pos_max: [f64; 3],
    pub du_pos_max: [f64; 3],
    /// Attitude loop torques, moves and the moving bounds (zero in `Attitude` mode).
    pub tau: [f64; 3],
    pub dtau: [f64; 3],
    pub tau_max: [f64; 3],
    pub dtau_max: [f64; 3],
    /// True motor speeds, rad/s, and the commanded ones.
    pub w: [f64; 4],
    pub w_cmd: [f64; 4],
    pub servo_angle: f64,
    pub position_updated: bool,
    /// QP outcome codes: 0 solved, 1 infeasible, 2 max iterations, 3 numerical.
    pub qp_pos_status: u8,
    pub qp_pos_iterations: usize,
    pub qp_pos_time_s: f64,
    pub qp_att_status: u8,
    pub qp_att_iterations: usize,
    pub qp_att_time_s: f64,
    pub fallback: bool,
}

/// Count and worst size of bound violations.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Violations {
    pub count: usize,
    pub worst: f64,
}

impl Violations {
    pub fn add(&mut self, v: f64) {
        if v > 1e-9 {
            self.count += 1;
            self.worst = self.worst.max(v);
        }
    }
}

/// Median, 99th percentile and maximum, s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Timing {
    pub median_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl Timing {
    pub fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Self {
            median_s: at(0.5),
            p99_s: at(0.99),
            max_s: *v.last().unwrap_or(&0.0),
        }
    }
}

/// What a flight achieved (all on the TRUE state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightSummary {
    pub mode: OutputMode,
    pub duration_s: f64,
    pub max_xy_error_m: f64,
    pub rms_xy_error_m: f64,
    pub max_z_error_m: f64,
    pub rms_z_error_m: f64,
    /// Largest |roll|, |pitch| or |yaw| difference between the true attitude
    /// and the attitude target flown. With the seed's one-sided noise
    /// (mean 0.005 rad) this includes that bias: the controller can only
    /// null the attitude it measures.
    pub max_attitude_error_rad: f64,
    /// The same outside the disturbance's recovery window (if any).
    pub max_attitude_error_undisturbed_rad: f64,
    /// The same on the REPORTED attitude (true + measurement noise) instead
    /// of the true one: the seed's simulation has one state, noise
    /// included, which its controller feeds back and its Fig. 7a plots.
    pub max_attitude_error_reported_rad: f64,
    pub u_violations: Violations,
    pub du_violations: Violations,
    pub qp_position: Timing,
    pub qp_attitude: Timing,
    pub fallbacks: u64,
    /// min over corridor legs of D − max-axis |lateral offset| − l (true state).
    pub min_clearance_m: Option<f64>,
    /// Time from the disturbance until the position error (3-D) stays below
    /// 0.02 m (`None` without a disturbance, or when the vehicle was lost).
    pub disturbance_recovery_s: Option<f64>,
    /// Largest xy error outside the first 0.5 s after the disturbance.
    pub max_xy_error_undisturbed_m: f64,
    /// The plan was flown to its end (the governor's holds fit into
    /// `max_delay_s`).
    pub completed: bool,
    /// Flight seconds the governor added to the plan (0: flown on time).
    pub plan_delay_s: f64,
    /// Largest tilt of the true attitude, rad.
    pub max_tilt_rad: f64,
    /// What went wrong (empty: nothing): a tumble, a ground contact (the
    /// flight stops there), a wall strike, a plan not flown to its end.
    pub failures: Vec<Failure>,
    pub wall_time_s: f64,
    /// Simulated seconds per wall-clock second.
    pub real_time_factor: f64,
}

impl FlightSummary {
    /// Any failure: the flight did not do what it was asked safely.
    pub fn failed(&self) -> bool {
        !self.failures.is_empty()
    }
}

/// A flight's log and summary.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightLog {
    pub rows: Vec<FlightRow>,
    pub summary: FlightSummary,
    /// The first position and attitude QPs after the disturbance time (or
    /// the last ones), for `--export-mpc-qp`.
    pub position_qp: Option<crate::qp_json::QpJson>,
    pub attitude_qp: Option<crate::qp_json::QpJson>,
}

fn status_code(s: crate::control::qp::QpStatus) -> u8 {
    use crate::control::qp::QpStatus::*;
    match s {
        Solved => 0,
        Infeasible => 1,
        MaxIterations => 2,
        NumericalError => 3,
    }
}

fn plan_row(v: &Vehicle, tr: &Trajectory, t: f64) -> [f64; 10] {
    let f = tr.flat_output(t);
    let (r, p, y) = match FlatState::from_flat(v, &f) {
        Ok(s) => (s.roll, s.pitch, s.yaw),
        Err(_) => (0.0, 0.0, tr.yaw),
    };
    let (pos, vel) = (f.pos[0], f.pos[1]);
    [pos.x, pos.y, pos.z, vel.x, vel.y, vel.z, r, p, y, f.arm[0]]
}

fn state_row(s: &PlantState) -> [f64; 10] {
    let (r, p, y) = s.euler();
    [
        s.pos.x, s.pos.y, s.pos.z, s.vel.x, s.vel.y, s.vel.z, r, p, y, s.arm,
    ]
}

/// Lateral offset of `p` from the segment's line, per-axis max.
fn lateral_offset(leg: &CorridorLeg, p: &Vector3<f64>) -> f64 {
    let d = leg.to - leg.from;
    let rel = p - leg.from;
    let n = d.norm();
    let off = if n > 1e-12 {
        let u = d / n;
        rel - u * rel.dot(&u)
    } else {
        rel
    };
    off.amax()
}

/// Fly `trajectory` with the controller on the SITL plant.
pub fn fly(
    vehicle: &Vehicle,
    trajectory: &Trajectory,
    cfg: &FlightConfig,
) -> Result<FlightLog, FlightError> {
    fly_with_progress(vehicle, trajectory, cfg, &mut |_, _| {})
}

/// [`fly`], calling `progress(t, total)` after every control step with the
/// simulated seconds flown so far and the flight's total (plan duration plus
/// `extra_time`), e.g. for a progress bar. The last call has `t == total`.
pub fn fly_with_progress(
    vehicle: &Vehicle,
    trajectory: &Trajectory,
    cfg: &FlightConfig,
    progress: &mut dyn FnMut(f64, f64),
) -> Result<FlightLog, FlightError> {
    if trajectory.segments.is_empty() {
        return Err(FlightError::EmptyTrajectory);
    }
    if !(cfg.extra_time.is_finite() && cfg.extra_time >= 0.0) {
        return Err(FlightError::ExtraTime(cfg.extra_time));
    }
    if !(cfg.noise.is_finite() && cfg.noise >= 0.0) {
        return Err(FlightError::Noise(cfg.noise));
    }
    if let Some(tc) = cfg.estimator_time_constant {
        if !(tc.is_finite() && tc > 0.0) {
            return Err(FlightError::Estimator(tc));
        }
    }
    if !(cfg.max_delay_s.is_finite() && cfg.max_delay_s >= 0.0) {
        return Err(FlightError::MaxDelay(cfg.max_delay_s));
    }
    let mut ctrl = Controller::new(vehicle, cfg.control.clone())?;
    let entrances: Vec<f64> = cfg.legs.iter().map(|l| l.t_start).collect();
    let mut governor = match cfg.governor {
        Some(g) => Some(ReferenceGovernor::new(g, &entrances)?),
        None => None,
    };
    let mut pcfg = cfg.plant.clone();
    pcfg.seed = cfg.seed;
    match cfg.noise_model {
        NoiseModel::State => {
            pcfg.measurement_noise.amplitude = 0.0;
            pcfg.state_noise.amplitude = cfg.noise;
        }
        NoiseModel::Measurement => {
            pcfg.measurement_noise.amplitude = cfg.noise;
            pcfg.state_noise.amplitude = 0.0;
        }
    }
    if cfg.disturbance.is_some() {
        pcfg.disturbance = cfg.disturbance.clone();
    }
    let t0 = trajectory.start_time();
    let dt_c = ctrl.attitude_period();
    let sub = (dt_c / pcfg.dt).round();
    if sub < 1.0 || (sub * pcfg.dt - dt_c).abs() > 1e-9 * dt_c {
        return Err(FlightError::StepRatio {
            attitude_s: dt_c,
            plant_s: pcfg.dt,
        });
    }
    let sub = sub as usize;
    let plant_dt = pcfg.dt;
    let truth = cfg.plant_vehicle.as_ref().unwrap_or(vehicle);
    let mut start = Plant::hover_state(truth, trajectory.position(t0), trajectory.arm(t0));
    start.on_ground = false;
    let mut plant = Plant::try_with_state(truth.clone(), pcfg.clone(), start)?;
    let mut fc = AttitudeController::new(vehicle, cfg.fc_gains);
    let mode = cfg.control.mode;

    let total = trajectory.duration() + cfg.extra_time;
    let n_steps = (total / dt_c).floor() as usize + 1;
    // The plan time of the last step, and how many steps the governor may add.
    let tau_end = t0 + (n_steps - 1) as f64 * dt_c;
    let max_steps = n_steps + (cfg.max_delay_s / dt_c).ceil() as usize;
    let mut completed = false;
    let mut rows = Vec::with_capacity(n_steps);
    let disturbance_t = pcfg.disturbance.as_ref().map(|d| d.time);
    let mut position_qp = None;
    let mut attitude_qp = None;
    let mut filter = cfg.estimator_time_constant.map(|tc| {
        let m = plant.measured();
        Complementary::new(m.pos, m.attitude, tc)
    });
    let mut touchdown: Option<Touchdown> = None;
    let wall = Instant::now();
    for k in 0..max_steps {
        // Plant time runs from 0; the plan's time base starts at t0.
        let tp = plant.time();
        let t = t0 + tp;
        let m = plant.measured();
        let (pos, attitude) = match &filter {
            Some(f) => (f.pos, f.attitude),
            None => (m.pos, m.attitude),
        };
        let clock = match governor.as_mut() {
            // Errors to the reference now, as estimated.
            Some(g) => g.clock_for(t, &pos, &m.vel, trajectory),
            None => PlanClock::on_time(t),
        };
        // τ = t − delay: exactly t while the governor never held.
        let tau = clock.tau;
        let est = Estimate {
            t: tau,
            pos,
            vel: m.vel,
            attitude,
            body_rate: m.body_rate,
            arm: m.arm,
            arm_rate: m.arm_rate,
        };
        let out: ControlOutput = ctrl.step_governed(&est, trajectory, &clock);
        let truth = *plant.state();
        let d = out.diagnostics;
        let att = d.attitude;
        let (mr, mp, my) = m.euler();
        let mut reference = plan_row(vehicle, trajectory, tau);
        for v in &mut reference[3..6] {
            *v *= clock.rate;
        }
        rows.push(FlightRow {
            t,
            plan_t: tau,
            plan_rate: clock.rate,
            state: state_row(&truth),
            reference,
            target_rpy: d.target_rpy,
            reported_rpy: [mr, mp, my],
            u_pos: d.position.u,
            du_pos: d.position.du,
            u_pos_min: d.position.u_min,
            u_pos_max: d.position.u_max,
            du_pos_max: d.position.du_max,
            tau: att.map_or([0.0; 3], |a| a.u),
            dtau: att.map_or([0.0; 3], |a| a.du),
            tau_max: att.map_or([0.0; 3], |a| a.u_max),
            dtau_max: att.map_or([0.0; 3], |a| a.du_max),
            w: truth.motor_speed,
            w_cmd: out.motor_speed,
            servo_angle: out.servo_angle,
            position_updated: d.position_updated,
            qp_pos_status: status_code(d.position.status),
            qp_pos_iterations: d.position.iterations,
            qp_pos_time_s: d.position.solve_time_s,
            qp_att_status: att.map_or(0, |a| status_code(a.status)),
            qp_att_iterations: att.map_or(0, |a| a.iterations),
            qp_att_time_s: att.map_or(0.0, |a| a.solve_time_s),
            fallback: d.bad_estimate || d.position.fallback || att.is_some_and(|a| a.fallback),
        });
        // Keep the first QPs at or after the disturbance (the interesting
        // ones), otherwise the latest.
        let keep = match disturbance_t {
            Some(td) => t - t0 < td || position_qp.is_none(),
            None => true,
        };
        if keep && d.position_updated {
            position_qp = ctrl.export_qp(crate::control::Loop::Position);
        }
        if keep {
            attitude_qp = ctrl.export_qp(crate::control::Loop::Attitude);
        }
        if tau >= tau_end - 1e-9 * dt_c.max(tau_end.abs()) {
            completed = true;
            progress(total, total);
            break;
        }
        if k + 1 == max_steps {
            break;
        }
        progress(tau - t0, total);
        match mode {
            OutputMode::Direct => {
                let cmd = ActuatorCommand {
                    motor_speed: out.motor_speed,
                    servo_angle: out.servo_angle,
                };
                for _ in 0..sub {
                    plant.step(&cmd);
                    if let Some(f) = filter.as_mut() {
                        filter_update(f, &plant.measured(), plant_dt);
                    }
                }
            }
            OutputMode::Attitude => {
                for _ in 0..sub {
                    let w = fc.update(
                        &plant.measured(),
                        &out.attitude_target,
                        out.thrust,
                        plant_dt,
                    );
                    plant.step(&ActuatorCommand {
                        motor_speed: w,
                        servo_angle: out.servo_angle,
                    });
                    if let Some(f) = filter.as_mut() {
                        filter_update(f, &plant.measured(), plant_dt);
                    }
                }
            }
        }
        if let Some(g) = governor.as_mut() {
            g.advance(dt_c);
        }
        if plant.state().on_ground {
            // The flight starts in the air: any touch-down is a loss.
            touchdown = plant.last_touchdown();
            break;
        }
    }
    let wall_time = wall.elapsed().as_secs_f64();
    let mut monitor = OutcomeMonitor::default();
    if let Some(td) = touchdown {
        monitor.ground_contact(td.t, td.speed, td.tilt, td.crashed);
    }
    let mut summary = summarize(
        &rows,
        cfg,
        mode,
        ctrl.fallback_count(),
        t0,
        disturbance_t,
        wall_time,
        &mut monitor,
    );
    summary.completed = completed;
    summary.plan_delay_s = governor.as_ref().map_or(0.0, |g| g.delay());
    summary.failures = monitor.failures(completed, summary.plan_delay_s);
    if touchdown.is_some() {
        // Lost before it could settle: no recovery time to speak of.
        summary.disturbance_recovery_s = None;
    }
    Ok(FlightLog {
        rows,
        summary,
        position_qp,
        attitude_qp,
    })
}

/// One plant step of the estimator on the plant's measurement.
fn filter_update(f: &mut Complementary, m: &PlantState, dt: f64) {
    f.predict(&m.vel, &m.body_rate, dt);
    f.correct_position(&m.pos, dt);
    f.correct_attitude(&m.attitude, dt);
}

#[allow(clippy::too_many_arguments)]
fn summarize(
    rows: &[FlightRow],
    cfg: &FlightConfig,
    mode: OutputMode,
    fallbacks: (u64, u64),
    t0: f64,
    disturbance_t: Option<f64>,
    wall_time: f64,
    monitor: &mut OutcomeMonitor,
) -> FlightSummary {
    let mut s = FlightSummary {
        mode,
        duration_s: rows.last().map_or(0.0, |r| r.t - t0),
        max_xy_error_m: 0.0,
        rms_xy_error_m: 0.0,
        max_z_error_m: 0.0,
        rms_z_error_m: 0.0,
        max_attitude_error_rad: 0.0,
        max_attitude_error_undisturbed_rad: 0.0,
        max_attitude_error_reported_rad: 0.0,
        u_violations: Violations::default(),
        du_violations: Violations::default(),
        qp_position: Timing::default(),
        qp_attitude: Timing::default(),
        fallbacks: fallbacks.0 + fallbacks.1,
        min_clearance_m: None,
        disturbance_recovery_s: None,
        max_xy_error_undisturbed_m: 0.0,
        completed: false,
        plan_delay_s: 0.0,
        max_tilt_rad: 0.0,
        failures: Vec::new(),
        wall_time_s: wall_time,
        real_time_factor: 0.0,
    };
    let in_window = |t: f64| disturbance_t.is_some_and(|td| t - t0 >= td && t - t0 < td + 0.5);
    let (mut sxy, mut sz) = (0.0, 0.0);
    let mut pos_times = Vec::new();
    let mut att_times = Vec::new();
    let mut last_bad: Option<f64> = None;
    for r in rows {
        let exy =
            ((r.state[0] - r.reference[0]).powi(2) + (r.state[1] - r.reference[1]).powi(2)).sqrt();
        let ez = (r.state[2] - r.reference[2]).abs();
        s.max_xy_error_m = s.max_xy_error_m.max(exy);
        s.max_z_error_m = s.max_z_error_m.max(ez);
        sxy += exy * exy;
        sz += ez * ez;
        let eatt = (0..3)
            .map(|i| frames::wrap_pi(r.state[6 + i] - r.target_rpy[i]).abs())
            .fold(0.0, f64::max);
        s.max_attitude_error_rad = s.max_attitude_error_rad.max(eatt);
        let erep = (0..3)
            .map(|i| frames::wrap_pi(r.reported_rpy[i] - r.target_rpy[i]).abs())
            .fold(0.0, f64::max);
        s.max_attitude_error_reported_rad = s.max_attitude_error_reported_rad.max(erep);
        if !in_window(r.t) {
            s.max_attitude_error_undisturbed_rad = s.max_attitude_error_undisturbed_rad.max(eatt);
            s.max_xy_error_undisturbed_m = s.max_xy_error_undisturbed_m.max(exy);
        }
        if let Some(td) = disturbance_t {
            let e3 = (exy * exy + ez * ez).sqrt();
            if r.t - t0 >= td && e3 >= 0.02 {
                last_bad = Some(r.t - t0);
            }
        }
        if r.position_updated {
            pos_times.push(r.qp_pos_time_s);
            for i in 0..3 {
                s.u_violations
                    .add((r.u_pos[i] - r.u_pos_max[i]).max(r.u_pos_min[i] - r.u_pos[i]));
                s.du_violations.add(r.du_pos[i].abs() - r.du_pos_max[i]);
            }
        }
        if mode == OutputMode::Direct {
            att_times.push(r.qp_att_time_s);
            for i in 0..3 {
                s.u_violations.add(r.tau[i].abs() - r.tau_max[i]);
                s.du_violations.add(r.dtau[i].abs() - r.dtau_max[i]);
            }
        }
        let mut clearance: Option<f64> = None;
        for leg in &cfg.legs {
            // In the corridor while the plan's clock is inside the leg (the
            // planner's corridor constraint holds on that time interval; the
            // paper mission's hairpin at P2 flies its approach beside the
            // corridor, so a geometric slab test would not do).
            if r.plan_t >= leg.t_start && r.plan_t <= leg.t_end {
                let p = Vector3::new(r.state[0], r.state[1], r.state[2]);
                let big_d = if leg.corridor.physical_half_width > 0.0 {
                    leg.corridor.physical_half_width
                } else {
                    leg.corridor.half_width
                };
                let c = big_d - lateral_offset(leg, &p) - r.state[9];
                clearance = Some(clearance.map_or(c, |m: f64| m.min(c)));
            }
        }
        if let Some(c) = clearance {
            s.min_clearance_m = Some(s.min_clearance_m.map_or(c, |m: f64| m.min(c)));
        }
        let tilt = outcome::tilt_of(r.state[6], r.state[7]);
        s.max_tilt_rad = s.max_tilt_rad.max(tilt);
        monitor.sample(r.t - t0, tilt, clearance);
    }
    let n = rows.len().max(1) as f64;
    s.rms_xy_error_m = (sxy / n).sqrt();
    s.rms_z_error_m = (sz / n).sqrt();
    s.qp_position = Timing::of(pos_times);
    s.qp_attitude = Timing::of(att_times);
    if let Some(td) = disturbance_t {
        s.disturbance_recovery_s = Some(last_bad.map_or(0.0, |tb| tb - td + 0.0));
    }
    s.real_time_factor = if wall_time > 0.0 {
        s.duration_s / wall_time
    } else {
        f64::INFINITY
    };
    s
}

/// The CSV columns (INTERFACES.md §2 names first).
pub const CSV_HEADER: &str = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,arm,\
x_ref,y_ref,z_ref,vx_ref,vy_ref,vz_ref,roll_ref,pitch_ref,yaw_ref,arm_ref,\
w1,w2,w3,w4,roll_cmd,pitch_cmd,yaw_cmd,\
u_roll,u_pitch,u_thrust,du_roll,du_pitch,du_thrust,\
u_roll_min,u_roll_max,u_thrust_min,u_thrust_max,du_tilt_max,du_thrust_max,\
tau1,tau2,tau3,dtau1,dtau2,dtau3,tau1_max,tau2_max,tau3_max,dtau1_max,dtau2_max,dtau3_max,\
w1_cmd,w2_cmd,w3_cmd,w4_cmd,servo_angle,position_updated,\
qp_pos_status,qp_pos_iterations,qp_pos_time_s,qp_att_status,qp_att_iterations,qp_att_time_s,fallback";

impl FlightLog {
    /// Write the log as CSV (one row per control step).
    pub fn write_csv(&self, w: &mut impl Write) -> std::io::Result<()> {
        writeln!(w, "{CSV_HEADER}")?;
        for r in &self.rows {
            let mut f: Vec<String> = Vec::with_capacity(70);
            f.push(format!("{:.4}", r.t));
            f.extend(r.state.iter().map(|v| format!("{v:.6}")));
            f.extend(r.reference.iter().map(|v| format!("{v:.6}")));
            f.extend(r.w.iter().map(|v| format!("{v:.3}")));
            f.extend(r.target_rpy.iter().map(|v| format!("{v:.6}")));
            f.extend(r.u_pos.iter().map(|v| format!("{v:.6}")));
            f.extend(r.du_pos.iter().map(|v| format!("{v:.6}")));
            for v in [
                r.u_pos_min[0],
                r.u_pos_max[0],
                r.u_pos_min[2],
                r.u_pos_max[2],
                r.du_pos_max[0],
                r.du_pos_max[2],
            ] {
                f.push(format!("{v:.6}"));
            }
            for a in [r.tau, r.dtau, r.tau_max, r.dtau_max] {
                f.extend(a.iter().map(|v| format!("{v:.6e}")));
            }
            f.extend(r.w_cmd.iter().map(|v| format!("{v:.3}")));
            f.push(format!("{:.6}", r.servo_angle));
            f.push((r.position_updated as u8).to_string());
            f.push(r.qp_pos_status.to_string());
            f.push(r.qp_pos_iterations.to_string());
            f.push(format!("{:.3e}", r.qp_pos_time_s));
            f.push(r.qp_att_status.to_string());
            f.push(r.qp_att_iterations.to_string());
            f.push(format!("{:.3e}", r.qp_att_time_s));
            f.push((r.fallback as u8).to_string());
            writeln!(w, "{}", f.join(","))?;
        }
        Ok(())
    }
}
