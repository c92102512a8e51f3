//! The closed loop in one process: the [`Controller`] flying the SITL plant
//! (`morphlink_sim::Plant`) along a [`Trajectory`], faster than real time.
//!
//! The plant steps at its own fixed step (1 ms by default); the controller
//! runs at its attitude rate on the plant's *measured* state (with the
//! configured measurement noise) and its commands are held between its
//! steps. In `Attitude` mode the flight controller's own, fixed-arm
//! `morphlink_sim::AttitudeController` turns the position loop's attitude
//! target and normalized thrust into motor speeds at every plant step, as a
//! real FC's rate loop would. That FC is built from the plant's vehicle
//! (`plant_vehicle`), as `morphlink-sitl` builds it: a real FC is tuned on
//! the airframe it flies, while the controller keeps its own model.
//!
//! Every error and clearance in the [`FlightSummary`] is measured on the
//! TRUE state, not the noisy one the controller sees.

pub mod burst;
pub mod chatter;
pub mod outcome;
pub mod settling;
mod summary;

pub use summary::{FlightSummary, Timing, Violations};

use crate::control::estimator::Measurement;
use crate::control::pilot::record::{CsvLayout, Truth};
use crate::control::pilot::{Pilot, PilotConfig, PilotError, PilotStep, StepRecord};
use crate::control::{
    ControlConfig, ControlError, Estimate, GovernorConfig, GovernorError, OutputMode,
};
use crate::mission::Corridor;
use crate::planner::trajectory::Trajectory;
use morphlink_sim::{
    ActuatorCommand, AttitudeController, AttitudeGains, DisturbanceConfig, Plant, PlantConfig,
    PlantError, PlantState, Touchdown,
};
use morphlink_vehicle::Vehicle;
use nalgebra::Vector3;
use outcome::OutcomeMonitor;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use summary::summarize;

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

impl From<PilotError> for FlightError {
    fn from(e: PilotError) -> Self {
        match e {
            PilotError::Control(e) => FlightError::Control(e),
            PilotError::Governor(e) => FlightError::Governor(e),
            PilotError::Estimator(tc) => FlightError::Estimator(tc),
        }
    }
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

/// A flight's log and summary.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightLog {
    /// The pilot's record of every control step, with the plant's truth.
    pub rows: Vec<StepRecord>,
    pub summary: FlightSummary,
    /// The first position and attitude QPs after the disturbance time (or
    /// the last ones), for `--export-mpc-qp`.
    pub position_qp: Option<crate::qp_json::QpJson>,
    pub attitude_qp: Option<crate::qp_json::QpJson>,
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
    validate(trajectory, cfg)?;
    let mut pilot = Pilot::new(
        vehicle,
        PilotConfig {
            control: cfg.control.clone(),
            estimator_time_constant: cfg.estimator_time_constant,
            governor: cfg.governor,
        },
    )?;
    let entrances: Vec<f64> = cfg.legs.iter().map(|l| l.t_start).collect();
    pilot.set_entrances(&entrances)?;
    let pcfg = plant_config(cfg);
    let t0 = trajectory.start_time();
    let dt_c = pilot.controller().attitude_period();
    let sub = plant_steps_per_control(dt_c, pcfg.dt)?;
    let truth = cfg.plant_vehicle.as_ref().unwrap_or(vehicle);
    let mut start = Plant::hover_state(truth, trajectory.position(t0), trajectory.arm(t0));
    start.on_ground = false;
    let mut plant = Plant::try_with_state(truth.clone(), pcfg.clone(), start)?;
    // The FC flies the plant's airframe, whatever the controller models.
    let mut fc = AttitudeController::new(truth, cfg.fc_gains);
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
    let mut est = pilot.observe(&measurement(&plant));
    let mut touchdown: Option<Touchdown> = None;
    let wall = Instant::now();
    for k in 0..max_steps {
        // Plant time runs from 0; the plan's time base starts at t0.
        let t = t0 + plant.time();
        let step = pilot.step(&est, trajectory, t);
        let (tau, out) = (step.clock.tau, step.output);
        let mut row = pilot.record(t, &step, trajectory);
        row.truth = Some(plant_truth(plant.state(), &plant.measured()));
        rows.push(row);
        // Keep the first QPs at or after the disturbance (the interesting
        // ones), otherwise the latest.
        let keep = match disturbance_t {
            Some(td) => t - t0 < td || position_qp.is_none(),
            None => true,
        };
        let ctrl = pilot.controller();
        if keep && out.diagnostics.position_updated {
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
        est = hold_commands(&mut plant, &mut fc, &mut pilot, &step, mode, sub);
        pilot.advance(dt_c);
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
        pilot.controller().fallback_count(),
        t0,
        disturbance_t,
        wall_time,
        &mut monitor,
    );
    summary.completed = completed;
    summary.plan_delay_s = pilot.governor().map_or(0.0, |g| g.delay());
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

/// Settings a flight cannot start with.
fn validate(trajectory: &Trajectory, cfg: &FlightConfig) -> Result<(), FlightError> {
    if trajectory.segments.is_empty() {
        return Err(FlightError::EmptyTrajectory);
    }
    if !(cfg.extra_time.is_finite() && cfg.extra_time >= 0.0) {
        return Err(FlightError::ExtraTime(cfg.extra_time));
    }
    if !(cfg.noise.is_finite() && cfg.noise >= 0.0) {
        return Err(FlightError::Noise(cfg.noise));
    }
    if !(cfg.max_delay_s.is_finite() && cfg.max_delay_s >= 0.0) {
        return Err(FlightError::MaxDelay(cfg.max_delay_s));
    }
    Ok(())
}

/// The plant's settings: the flight's seed, noise where the noise model
/// puts it, the burst.
fn plant_config(cfg: &FlightConfig) -> PlantConfig {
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
    pcfg
}

/// Plant steps per control period: a whole number, or the flight cannot
/// hold commands between steps exactly.
fn plant_steps_per_control(dt_c: f64, plant_dt: f64) -> Result<usize, FlightError> {
    let sub = (dt_c / plant_dt).round();
    if sub < 1.0 || (sub * plant_dt - dt_c).abs() > 1e-9 * dt_c {
        return Err(FlightError::StepRatio {
            attitude_s: dt_c,
            plant_s: plant_dt,
        });
    }
    Ok(sub as usize)
}

/// What the plant reports, as the pilot's estimator takes it (position
/// and attitude at every plant step).
fn measurement(plant: &Plant) -> Measurement {
    let m = plant.measured();
    Measurement {
        t: plant.time(),
        attitude: m.attitude,
        body_rate: m.body_rate,
        pos: m.pos,
        vel: m.vel,
        pos_t: plant.time(),
        arm: m.arm,
        arm_rate: m.arm_rate,
    }
}

/// Hold one control step's commands over `sub` plant steps (in Attitude
/// mode through the FC's own attitude loop at every plant step), the
/// estimator following each; the estimate at the end.
fn hold_commands(
    plant: &mut Plant,
    fc: &mut AttitudeController,
    pilot: &mut Pilot,
    step: &PilotStep,
    mode: OutputMode,
    sub: usize,
) -> Estimate {
    let plant_dt = plant.config().dt;
    let out = &step.output;
    // The thrust goes as it goes on MAVLink: normalized on the controller's
    // model, read back on the FC's airframe.
    let thrust = fc.thrust_of(step.actuators.thrust);
    let mut est = None;
    for _ in 0..sub {
        let motor_speed = match mode {
            OutputMode::Direct => out.motor_speed,
            OutputMode::Attitude => {
                fc.update(&plant.measured(), &out.attitude_target, thrust, plant_dt)
            }
        };
        plant.step(&ActuatorCommand {
            motor_speed,
            servo_angle: out.servo_angle,
        });
        est = Some(pilot.observe(&measurement(plant)));
    }
    est.unwrap_or_else(|| pilot.observe(&measurement(plant)))
}

/// The plant's truth at a control step.
fn plant_truth(s: &PlantState, measured: &PlantState) -> Truth {
    let (r, p, y) = s.euler();
    let (mr, mp, my) = measured.euler();
    Truth {
        state: [
            s.pos.x, s.pos.y, s.pos.z, s.vel.x, s.vel.y, s.vel.z, r, p, y, s.arm,
        ],
        reported_rpy: [mr, mp, my],
        w: s.motor_speed,
    }
}

impl FlightLog {
    /// Write the log as CSV (one row per control step; the pilot's record
    /// with the truth, `CsvLayout::SIM`).
    pub fn write_csv(&self, w: &mut impl std::io::Write) -> std::io::Result<()> {
        let layout = CsvLayout::SIM;
        writeln!(w, "{}", layout.header())?;
        let mut line = String::with_capacity(1024);
        for r in &self.rows {
            line.clear();
            layout.write_row(&mut line, r);
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    }
}
