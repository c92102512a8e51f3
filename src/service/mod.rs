//! `morphlink serve`: the companion-computer service.
//!
//! The service is a sans-IO core, [`Core`], and a thin tokio shell
//! ([`shell`]). The core is fed [`Input`]s — a frame from the flight
//! controller, a frame from a ground station (with its peer), a tick, a
//! finished plan — each with the time it happened, and answers with
//! [`Effect`]s: frames to send, a plan to make, a flight-log row. It never
//! reads a clock or touches a socket, so every mode transition, failsafe
//! and re-plan can be tested by feeding it inputs with synthetic time
//! (`tests.rs`). The shell owns the links, the planner worker, the flight
//! log file and the clock.
//!
//! The core's rooms, one concept each:
//! - `streams` (telemetry streams and their rates) and `telemetry` (what a
//!   ground station trusts: SYS_STATUS bits, GPS_RAW_INT …);
//! - `commands` (GCS messages, one handler per command family) with
//!   `access` (who may command, parameter checks) and `route`;
//! - `commander` (flight modes and every transition: take-off, hold, land,
//!   return, the end of each move), `modes` / `px4_mode` (mode requests);
//! - `missions` (planned uploads, mission starts, progress), `improve`
//!   (the full timing of a plan answered with its first), `replan` (an
//!   upload taking over in flight) and `refine` (the full timing of the
//!   rest of a mission taken over in flight);
//! - `fc_state` (the FC's state, the estimate, FC messages passed on);
//! - `control_step` (one control period on each FC ATTITUDE);
//! - `failsafe` (stale FC state, GCS loss, landing and crash detection).
//!
//! The control loop runs on each FC ATTITUDE, so it follows the SITL's
//! lockstep and real time alike and never waits on a ground station.

// The legacy mission messages and commands are still sent by MAVProxy and
// older ground stations; they are answered, not used.
#![allow(deprecated)]

mod access;
pub mod commander;
mod commands;
mod control_step;
pub mod failsafe;
pub mod fc_forward;
mod fc_state;
pub mod flight_log;
pub mod home;
mod improve;
mod missions;
mod modes;
pub mod params;
pub mod px4_mode;
mod refine;
pub mod replan;
pub mod rest;
pub mod route;
mod shell;
mod streams;
mod telemetry;
#[cfg(test)]
mod tests;

pub use shell::{run, run_until, Bound, ServeConfig, ServeError};

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavMessage, MavSeverity};
use morphlink_vehicle::{ArmServo, Vehicle};
use nalgebra::Vector3;

use crate::control::pilot::{Pilot, PilotError, StepRecord};
use crate::control::OutputMode;
use crate::gcs::command::CommandDedup;
use crate::gcs::mission_protocol::{MissionConfig, MissionProtocol};
use crate::gcs::params::ParamProtocol;
use crate::gcs::{Output, Remote, TextIds, TextSender};
use crate::link::{LinkEvent, PeerId, PeerPolicy};
use crate::mission::GeoPoint;
use crate::planner::trajectory::Trajectory;
use crate::planner::PlannerConfig;
use commander::FlightMode;
use fc_state::FcState;
use missions::{PlanDone, PlanJob, Planned, Starting};
use px4_mode::Px4Mode;
use streams::Stream;

/// PX4's force-disarm magic (param2 of COMPONENT_ARM_DISARM).
const FORCE_DISARM: f32 = 21196.0;

/// Our component id towards the FC (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const COMPANION_COMPONENT: u8 = 191;

/// Time to settle after a move ends before the next phase starts, s.
const SETTLE_S: f64 = 0.5;

/// Fastest the vehicle may move when a mission start begins, m/s.
const MAX_START_SPEED: f64 = 1.0;

/// What happened, as the shell hands it to the core.
#[derive(Debug)]
pub enum Input {
    /// A frame from the flight controller.
    Fc(LinkEvent),
    /// A frame from a ground station (the event names its peer).
    Gcs(LinkEvent),
    /// The periodic tick (telemetry streams, protocol timeouts, failsafes).
    Tick,
    /// A planning job asked for by [`Effect::Plan`] has finished.
    Planned(PlanDone),
}

/// What the core asks the shell to do, in order.
#[derive(Debug)]
pub enum Effect {
    /// A message to the FC, from the companion component.
    ToFc(MavMessage),
    /// A ground station's frame routed on to the FC as it came.
    ForwardToFc(Vec<u8>),
    /// A message to every ground-station link.
    ToGcs(MavMessage),
    /// An FC frame passed on to every ground-station link as it came.
    ForwardToGcs(Vec<u8>),
    /// A message to one ground-station peer.
    ToPeer(PeerId, MavMessage),
    /// A COMMAND_ACK for a command the dialect could not parse (an
    /// unknown MAV_CMD): the shell frames it with the link's sequence.
    RawCommandAck {
        to: Remote,
        command: u16,
        result: u8,
    },
    /// Plan `job` off the control path; the result comes back as
    /// [`Input::Planned`].
    Plan(PlanRequest),
    /// One flight-log row (only with a flight log).
    Log(Box<StepRecord>),
    /// The ground-station links' peer policy changed.
    PeerPolicy(PeerPolicy),
}

/// A planning job and what it is planned with.
#[derive(Debug)]
pub struct PlanRequest {
    pub job: PlanJob,
    pub home: GeoPoint,
    pub cfg: PlannerConfig,
}

impl PlanRequest {
    /// Run the planner (blocking: up to a second of CPU).
    pub fn run(self, vehicle: &Vehicle) -> PlanDone {
        missions::run_plan(vehicle, self)
    }
}

/// How the core starts.
#[derive(Debug, Clone)]
pub struct CoreConfig {
    pub vehicle: Vehicle,
    pub system_id: u8,
    /// Origin of local NED for global frames; `None`: learnt from the FC.
    pub home: Option<GeoPoint>,
    /// Emit [`Effect::Log`] rows.
    pub flight_log: bool,
    /// Unix time at the core's time zero (SYSTEM_TIME).
    pub unix_at_start: Duration,
}

/// What follows a move once it has settled.
#[derive(Debug, Clone, Copy, PartialEq)]
enum After {
    Hold,
    /// Mission start `id` (see [`Starting`]): fly its plan from t = 0 once
    /// it is planned; until then hold the start point.
    Mission {
        id: u64,
    },
    Land,
    /// Landing: disarm once on the ground.
    Disarm,
}

/// The reference being flown: trajectory time = FC time − `offset` − the
/// governor's delay (see [`Core::ref_time`]).
#[derive(Debug, Clone)]
struct Reference {
    traj: Arc<Trajectory>,
    offset: f64,
    after: After,
}

/// The reference at one instant (the last one sent to the FC).
#[derive(Debug, Clone, Copy)]
struct RefSample {
    /// FC time, s.
    t: f64,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    acc: Vector3<f64>,
    arm: f64,
}

/// The service's state between inputs. Times are the shell's monotonic
/// clock since start (`now` of [`Core::handle`]).
pub struct Core {
    vehicle: Vehicle,
    servo: ArmServo,
    home: home::Home,
    system_id: u8,
    /// Time of the input being handled.
    clock: Duration,
    unix_at_start: Duration,
    mp: MissionProtocol,
    params: ParamProtocol,
    dedup: CommandDedup,
    planned: Option<Arc<Planned>>,
    /// The held plan whose timing is being improved, if any.
    improving: Option<improve::Retiming>,
    /// The plan being flown (kept when a new upload replaces `planned`).
    active: Option<Arc<Planned>>,
    next_leg: usize,
    /// Wall time of the last full-timing plan, s: the lead of the next
    /// re-timing in flight is sized from it.
    plan_wall_s: f64,
    /// Wall time of the last first-timing plan (an upload's answer), s:
    /// the take-over margin of the next upload in flight.
    first_wall_s: f64,
    /// The rest of the plan flown being re-timed, if any.
    refining: Option<improve::Retiming>,
    /// FC time against wall time (a lockstep SITL runs faster than real
    /// time), from `fc_clock`, an (FC s, wall) anchor renewed each second.
    fc_rate: f64,
    fc_clock: Option<(f64, Duration)>,
    /// An in-flight plan is being made: the mission flown does not end
    /// (it holds its last point) until the result is in.
    replan_pending: bool,
    /// The mission start under way, if any; `start_id` numbers them.
    starting: Option<Starting>,
    start_id: u64,
    mode: FlightMode,
    reference: Option<Reference>,
    /// Estimator, governor, controller and actuator scaling (rebuilt
    /// from the parameters at each arming).
    pilot: Pilot,
    /// FC time (s) of the last control step, and since when the governor
    /// has been holding the plan's clock.
    last_step_t: Option<f64>,
    gov_hold_since: Option<f64>,
    output_mode: OutputMode,
    fc: FcState,
    /// Last reference sample sent to the FC.
    target: Option<RefSample>,
    gcs_heartbeat: Option<Duration>,
    gcs_lost: bool,
    streams: HashMap<u32, Stream>,
    texts: TextIds,
    /// When each FC message id was last passed on to the ground stations.
    forwarded: HashMap<u32, Duration>,
    /// Replies to a command, sent after its COMMAND_ACK.
    after_ack: Vec<(PeerId, MavMessage)>,
    flight_log: bool,
    /// The PX4 mode last announced to the ground stations.
    shown_mode: Option<Px4Mode>,
    sensors: telemetry::FcSensors,
    access: access::Access,
    fs: failsafe::Failsafe,
    /// Effects of the input being handled.
    out: Vec<Effect>,
}

impl Core {
    /// A core with parameter table `params`; also the effects of start-up
    /// (the peer policy). Bad controller parameters are an error here, so
    /// they are reported at start, not at the first arming.
    pub fn new(cfg: CoreConfig, params: ParamProtocol) -> Result<(Self, Vec<Effect>), PilotError> {
        let now = Duration::ZERO;
        let pilot = control_step::pilot_of(&cfg.vehicle, &params)?;
        let mut core = Core {
            pilot,
            last_step_t: None,
            gov_hold_since: None,
            servo: ArmServo::new(&cfg.vehicle),
            vehicle: cfg.vehicle,
            home: home::Home::new(cfg.home),
            system_id: cfg.system_id,
            clock: now,
            unix_at_start: cfg.unix_at_start,
            mp: MissionProtocol::new(MissionConfig {
                system_id: cfg.system_id,
                ..MissionConfig::default()
            }),
            params,
            dedup: CommandDedup::default(),
            planned: None,
            improving: None,
            active: None,
            next_leg: 0,
            plan_wall_s: 2.0,
            first_wall_s: 0.2,
            refining: None,
            fc_rate: 1.0,
            fc_clock: None,
            replan_pending: false,
            starting: None,
            start_id: 0,
            mode: FlightMode::Standby,
            reference: None,
            output_mode: OutputMode::Direct,
            fc: FcState::default(),
            target: None,
            gcs_heartbeat: None,
            gcs_lost: false,
            streams: HashMap::new(),
            texts: TextIds::new(TextSender::Core),
            after_ack: Vec::new(),
            forwarded: HashMap::new(),
            flight_log: cfg.flight_log,
            shown_mode: None,
            sensors: telemetry::FcSensors::default(),
            access: access::Access::default(),
            fs: failsafe::Failsafe::default(),
            out: Vec::new(),
        };
        core.init_streams(now);
        core.apply_access_params();
        core.build_pilot()?;
        let effects = std::mem::take(&mut core.out);
        Ok((core, effects))
    }

    /// Handle one input that happened at `now` (the shell's monotonic
    /// clock since start): what to do about it.
    pub fn handle(&mut self, now: Duration, input: Input) -> Vec<Effect> {
        self.clock = self.clock.max(now);
        match input {
            Input::Fc(ev) => self.on_fc(ev),
            Input::Gcs(ev) => self.on_gcs(ev),
            Input::Tick => self.on_tick(),
            Input::Planned(done) => self.on_planned(done),
        }
        std::mem::take(&mut self.out)
    }

    /// The commander's mode now.
    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    fn now(&self) -> Duration {
        self.clock
    }

    fn param(&self, name: &str) -> f32 {
        self.params.get(name).unwrap_or_else(|| {
            tracing::error!("parameter {name} missing from the table");
            0.0
        })
    }

    fn send_gcs(&mut self, msg: &MavMessage) {
        self.out.push(Effect::ToGcs(msg.clone()));
    }

    fn send_fc(&mut self, msg: &MavMessage) {
        self.out.push(Effect::ToFc(msg.clone()));
    }

    fn send_peer(&mut self, peer: PeerId, msg: MavMessage) {
        self.out.push(Effect::ToPeer(peer, msg));
    }

    fn deliver<E>(&mut self, out: &Output<E>) {
        for o in &out.send {
            self.out.push(Effect::ToPeer(o.to.peer, o.msg.clone()));
        }
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        tracing::info!("STATUSTEXT {text}");
        for m in self.texts.text(severity, text) {
            self.send_gcs(&m);
        }
    }

    fn on_tick(&mut self) {
        self.stream_tick();
        let out = self.mp.poll(self.now());
        self.deliver(&out);
        self.mission_events(out.events);
        self.failsafes();
        self.announce_mode_change();
    }
}

fn fc_command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    crate::gcs::command::command_long(command, [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0], (1, 1), 0)
}
