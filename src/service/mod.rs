//! `morphlink serve`: the companion-computer service.
//!
//! One tokio task owns all state and reacts to three things: frames from
//! the links (ground stations and the flight controller), plan results from
//! the planner worker, and a 10 ms wall-clock tick (telemetry, protocol
//! timeouts, failsafes). The control loop runs inside the FC-frame handler,
//! once per FC ATTITUDE, so it follows the SITL's lockstep and real time
//! alike and never waits on a ground station. Planning runs on the
//! blocking pool so a long solve never stalls the control loop.

// The legacy mission messages and commands are still sent by MAVProxy and
// older ground stations; they are answered, not used.
#![allow(deprecated)]

mod access;
pub mod commander;
pub mod failsafe;
pub mod fc_forward;
pub mod flight_log;
pub mod home;
mod modes;
pub mod params;
pub mod px4_mode;
pub mod replan;
pub mod rest;
pub mod route;
mod telemetry;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage,
    MavMissionResult, MavModeFlag, MavProtocolCapability, MavResult, MavSeverity, MavState,
    MavType, MavVtolState, PositionTargetTypemask, ATTITUDE_DATA, AUTOPILOT_VERSION_DATA,
    COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, MISSION_ITEM_REACHED_DATA, NAMED_VALUE_FLOAT_DATA,
    POSITION_TARGET_LOCAL_NED_DATA, SET_ACTUATOR_CONTROL_TARGET_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::MavHeader;
use morphlink_vehicle::{ActuatorScaling, ArmServo, Vehicle};
use nalgebra::{UnitQuaternion, Vector3};
use num_traits::FromPrimitive;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio::time::Instant;

use crate::control::estimator::Complementary;
use crate::control::{ControlConfig, ControlError, Controller, Estimate, OutputMode};
use crate::gcs::command::{raw_command_ack, CommandCheck, CommandDedup, RawCommand};
use crate::gcs::mission_protocol::{MissionConfig, MissionEvent, MissionProtocol};
use crate::gcs::params::{ParamError, ParamEvent, ParamProtocol};
use crate::gcs::{status_text, Output, Remote};
use crate::link::signing::{load_key, SigningKeyError};
use crate::link::{
    Endpoint, LinkError, LinkEvent, LinkHub, LinkId, Signing, Target, TlogError, TlogWriter,
};
use crate::mission::{GeoPoint, Mission, MissionItem, MissionLimits};
use crate::planner::trajectory::Trajectory;
use crate::planner::{self, Plan, PlanError, PlannerConfig, StartState};
use commander::{smooth_move, smooth_move_morph, FlightMode, Refusal};
use px4_mode::{ModeRequest, Px4Mode};

/// PX4's force-disarm magic (param2 of COMPONENT_ARM_DISARM).
const FORCE_DISARM: f32 = 21196.0;
/// Our component id towards the FC (MAV_COMP_ID_ONBOARD_COMPUTER).
const COMPANION_COMPONENT: u8 = 191;
/// Time to settle after a move ends before the next phase starts, s.
const SETTLE_S: f64 = 0.5;
/// Fastest the vehicle may move when a mission start begins, m/s.
const MAX_START_SPEED: f64 = 1.0;
/// Inbound queue of the FC link: several seconds of its telemetry.
const FC_QUEUE: usize = 1024;

/// Everything `serve` needs to start.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub gcs: Vec<Endpoint>,
    pub fc: Endpoint,
    pub vehicle: Vehicle,
    pub params_file: Option<PathBuf>,
    pub tlog: Option<PathBuf>,
    /// Signs and checks the ground-station links.
    pub signing_key: Option<PathBuf>,
    /// Signs and checks the FC link (may be the same key file).
    pub fc_signing_key: Option<PathBuf>,
    pub system_id: u8,
    /// Origin of local NED for missions in global frames (`--home`);
    /// `None`: learnt from the FC (see [`home`]).
    pub home: Option<GeoPoint>,
    /// CSV of every control step while flying (`flight_log::COLUMNS`).
    pub flight_log: Option<PathBuf>,
    /// Where signing timestamps persist (`--signing-state`; default beside
    /// `params_file`, see [`crate::link::SigningStore::beside`]).
    pub signing_state: Option<PathBuf>,
}

/// The addresses the links are bound to (port 0 resolved), once open.
#[derive(Debug, Clone)]
pub struct Bound {
    pub gcs: Vec<Option<std::net::SocketAddr>>,
    pub fc: Option<std::net::SocketAddr>,
}

#[derive(Debug, Error)]
pub enum ServeError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("parameters: {0}")]
    Params(#[from] ParamError),
    #[error("tlog: {0}")]
    Tlog(#[from] TlogError),
    #[error("signing key: {0}")]
    Signing(#[from] SigningKeyError),
    #[error(transparent)]
    SigningState(#[from] crate::link::signing::SigningStoreError),
    #[error("controller settings: {0}")]
    Control(#[from] ControlError),
    #[error("system id must be 1..=255")]
    SystemId,
    #[error("flight log {path}: {source}")]
    FlightLog {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The latest FC state, each piece with the wall time it arrived.
#[derive(Debug, Default)]
struct FcState {
    attitude: Option<(ATTITUDE_DATA, Instant)>,
    position: Option<(LOCAL_POSITION_NED_DATA, Instant)>,
    /// Arm length (m), its rate (m/s) and the FC time (ms) it was measured.
    arm: Option<(f64, f64, u32)>,
    armed: bool,
    stale_reported: bool,
    /// Filtered position and attitude, the FC time (ms) of the last
    /// attitude step and of the last position fix used.
    filter: Option<(Complementary, u32, u32)>,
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

/// The reference being flown: trajectory time = FC time − `offset`.
#[derive(Debug, Clone)]
struct Reference {
    traj: Arc<Trajectory>,
    offset: f64,
    after: After,
}

/// The reference at one instant: FC time (s), position, velocity,
/// acceleration (NED) and arm length (m).
type RefSample = (f64, Vector3<f64>, Vector3<f64>, Vector3<f64>, f64);

/// A validated and planned mission.
#[derive(Debug)]
struct Planned {
    mission: Mission,
    plan: Plan,
    /// Index of `plan.legs[0]` among the whole mission's legs (> 0 for a
    /// plan of the rest of a mission, started at a later leg).
    first_leg: usize,
    /// The planner settings it was made with: the rest of the mission is
    /// planned with the same ones.
    cfg: PlannerConfig,
}

/// A mission start under way: the vehicle flies to the start point while
/// the plan to fly from there is made (`plan` is `None` until it is in).
#[derive(Debug)]
struct Starting {
    id: u64,
    plan: Option<Arc<Planned>>,
}

type PlanResult = Result<Arc<Planned>, (MavMissionResult, String)>;

/// Where a planning job starts.
#[derive(Debug, Clone)]
enum PlanStart {
    /// The mission's own start, in hover (on the ground, or not in mission).
    Hover,
    /// In mission: from the reference `traj` (FC time = its time +
    /// `offset`) at FC time `at`, where the new plan takes over.
    InFlight {
        traj: Arc<Trajectory>,
        at: f64,
        state: StartState,
    },
    /// Mission start `id` at leg `leg` > 0 of the held mission: its legs
    /// from `leg` on, from hover (`state`) at that leg's start point. A
    /// plan's legs pass their waypoints at speed, so entering one mid-way
    /// from rest would step the reference.
    Resume {
        id: u64,
        leg: usize,
        state: StartState,
    },
}

/// One upload being planned.
#[derive(Debug, Clone)]
struct PlanJob {
    items: Vec<MissionItem>,
    start: PlanStart,
    /// Planning attempts made for this upload (in-flight ones that came too
    /// late are retried).
    attempt: u32,
}

/// A finished planning job.
#[derive(Debug)]
struct PlanDone {
    job: PlanJob,
    res: PlanResult,
}

/// A telemetry stream to the ground stations.
#[derive(Debug, Clone, Copy)]
struct Stream {
    interval: Option<Duration>,
    next: Instant,
    default: Duration,
}

struct Service {
    hub: LinkHub,
    gcs_links: Vec<LinkId>,
    fc_link: LinkId,
    vehicle: Vehicle,
    scaling: ActuatorScaling,
    servo: ArmServo,
    home: home::Home,
    system_id: u8,
    start: Instant,
    mp: MissionProtocol,
    params: ParamProtocol,
    dedup: CommandDedup,
    planned: Option<Arc<Planned>>,
    /// The plan being flown (kept when a new upload replaces `planned`).
    active: Option<Arc<Planned>>,
    next_leg: usize,
    plan_tx: mpsc::Sender<PlanDone>,
    /// Wall time of the last plan, s: the take-over margin of the next
    /// in-flight plan is sized from it.
    plan_wall_s: f64,
    /// FC time against wall time (a lockstep SITL runs faster than real
    /// time), from `fc_clock`, an (FC s, wall) anchor renewed each second.
    fc_rate: f64,
    fc_clock: Option<(f64, Instant)>,
    /// An in-flight plan is being made: the mission flown does not end
    /// (it holds its last point) until the result is in.
    replan_pending: bool,
    /// The mission start under way, if any; `start_id` numbers them.
    starting: Option<Starting>,
    start_id: u64,
    mode: FlightMode,
    reference: Option<Reference>,
    controller: Option<Controller>,
    output_mode: OutputMode,
    fc: FcState,
    /// Last reference sample sent to the FC.
    target: Option<RefSample>,
    gcs_heartbeat: Option<Instant>,
    gcs_lost: bool,
    streams: HashMap<u32, Stream>,
    text_id: u16,
    /// When each FC message id was last passed on to the ground stations.
    forwarded: HashMap<u32, Instant>,
    /// Replies to a command, sent after its COMMAND_ACK.
    after_ack: Vec<(crate::link::PeerId, MavMessage)>,
    flight_log: Option<flight_log::FlightLogWriter>,
    /// The PX4 mode last announced to the ground stations.
    shown_mode: Option<Px4Mode>,
    sensors: telemetry::FcSensors,
    access: access::Access,
    fs: failsafe::Failsafe,
}

/// Message ids of the streams whose rate SET_MESSAGE_INTERVAL can change.
const HEARTBEAT_ID: u32 = 0;
const SYS_STATUS_ID: u32 = 1;
const ATTITUDE_ID: u32 = 30;
const LOCAL_POSITION_ID: u32 = 32;
const MISSION_CURRENT_ID: u32 = 42;
const POSITION_TARGET_ID: u32 = 85;
const EXTENDED_SYS_STATE_ID: u32 = 245;
const NAMED_VALUE_FLOAT_ID: u32 = 251;
const AUTOPILOT_VERSION_ID: u32 = 148;
const HOME_POSITION_ID: u32 = 242;
const AVAILABLE_MODES_ID: u32 = 435;
const CURRENT_MODE_ID: u32 = 436;

/// Run the service until Ctrl-C (or the links fail to open), printing one
/// `LISTEN` line per link once they are open.
pub async fn run(cfg: ServeConfig) -> Result<(), ServeError> {
    let (gcs, fc) = (cfg.gcs.clone(), cfg.fc.clone());
    run_until(cfg, stop_signal(), move |b: &Bound| {
        for (ep, addr) in gcs.iter().zip(&b.gcs) {
            announce("gcs", ep, *addr);
        }
        announce("fc", &fc, b.fc);
    })
    .await
}

/// Run the service until `shutdown` completes; `on_bound` learns the bound
/// addresses once every link is open (in-process users such as
/// `morphlink demo` connect to them).
pub async fn run_until<S: std::future::Future>(
    cfg: ServeConfig,
    shutdown: S,
    on_bound: impl FnOnce(&Bound),
) -> Result<(), ServeError> {
    if cfg.system_id == 0 {
        return Err(ServeError::SystemId);
    }
    let (hub, mut rx) = LinkHub::new(4096);
    // Signing is per link: a flight controller on a wire usually does not
    // sign, the ground stations' radio link should.
    let gcs_signing = cfg.signing_key.as_deref().map(load_key).transpose()?;
    let fc_signing = cfg.fc_signing_key.as_deref().map(load_key).transpose()?;
    if let Some(path) = &cfg.tlog {
        hub.set_tlog(TlogWriter::create(path)?.boxed());
    }
    let flight_log = match &cfg.flight_log {
        Some(path) => Some(flight_log::FlightLogWriter::create(path).map_err(|source| {
            ServeError::FlightLog {
                path: path.clone(),
                source,
            }
        })?),
        None => None,
    };
    let mut gcs_links = Vec::new();
    let mut bound = Bound {
        gcs: Vec::new(),
        fc: None,
    };
    for ep in &cfg.gcs {
        let id = hub.open(ep).await?;
        hub.set_link_signing(id, gcs_signing.map(Signing::strict))?;
        bound.gcs.push(hub.local_addr(id)?);
        gcs_links.push(id);
    }
    // The FC's frames on a queue of their own, read first (below).
    let (fc_link, mut fc_rx) = hub.open_separate(&cfg.fc, FC_QUEUE).await?;
    hub.set_link_signing(fc_link, fc_signing.map(Signing::strict))?;
    bound.fc = hub.local_addr(fc_link)?;
    let store = cfg
        .signing_state
        .as_deref()
        .map(crate::link::SigningStore::new)
        .or_else(|| {
            cfg.params_file
                .as_deref()
                .map(crate::link::SigningStore::beside)
        });
    if let Some(store) = store.filter(|_| gcs_signing.is_some() || fc_signing.is_some()) {
        hub.persist_signing(store)?;
    }

    let proto = ParamProtocol::new(params::table()?, cfg.system_id, 1);
    let params = match &cfg.params_file {
        Some(p) => {
            let (proto, report) = proto.with_store(p)?;
            tracing::info!(?report, "parameters loaded from {}", p.display());
            proto
        }
        None => proto,
    };
    let (plan_tx, mut plan_rx) = mpsc::channel(4);
    let now = Instant::now();
    let mut svc = Service {
        hub: hub.clone(),
        gcs_links,
        fc_link,
        scaling: ActuatorScaling::new(&cfg.vehicle),
        servo: ArmServo::new(&cfg.vehicle),
        vehicle: cfg.vehicle.clone(),
        home: home::Home::new(cfg.home),
        system_id: cfg.system_id,
        start: now,
        mp: MissionProtocol::new(MissionConfig {
            system_id: cfg.system_id,
            ..MissionConfig::default()
        }),
        params,
        dedup: CommandDedup::default(),
        planned: None,
        active: None,
        next_leg: 0,
        plan_tx,
        plan_wall_s: 2.0,
        fc_rate: 1.0,
        fc_clock: None,
        replan_pending: false,
        starting: None,
        start_id: 0,
        mode: FlightMode::Standby,
        reference: None,
        controller: None,
        output_mode: OutputMode::Direct,
        fc: FcState::default(),
        target: None,
        gcs_heartbeat: None,
        gcs_lost: false,
        streams: HashMap::new(),
        text_id: 0,
        after_ack: Vec::new(),
        forwarded: HashMap::new(),
        flight_log,
        shown_mode: None,
        sensors: telemetry::FcSensors::default(),
        access: access::Access::default(),
        fs: failsafe::Failsafe::default(),
    };
    svc.init_streams(now);
    svc.apply_access_params();
    // Build once now so bad controller parameters are reported at start.
    svc.build_controller()?;
    svc.controller = None;
    on_bound(&bound);

    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        // Biased, in this order: an FC state waiting is handled before
        // anything else, so GCS traffic cannot delay the control cycle; the
        // 10 ms tick (telemetry, failsafes) and plan results come before GCS
        // messages, so a flood that keeps that queue full cannot starve them.
        tokio::select! {
            biased;
            ev = fc_rx.recv() => {
                let Some(ev) = ev else { break };
                svc.on_fc(ev);
            }
            _ = &mut shutdown => break,
            _ = tick.tick() => svc.on_tick(),
            Some(done) = plan_rx.recv() => svc.on_planned(done),
            ev = rx.recv() => {
                let Some(ev) = ev else { break };
                svc.on_gcs(ev);
            }
        }
    }
    if let Some(log) = svc.flight_log.as_mut() {
        log.flush();
    }
    hub.close();
    Ok(())
}

/// Ctrl-C, or SIGTERM on Unix (what service managers send): either stops
/// the service cleanly, so the signing state is saved.
async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

fn announce(side: &str, ep: &Endpoint, addr: Option<std::net::SocketAddr>) {
    // One line per link on stdout so scripts can learn ports bound as 0.
    match addr {
        Some(a) => println!("LISTEN {side} {ep} {a}"),
        None => println!("LISTEN {side} {ep} -"),
    }
    use std::io::Write;
    let _ = std::io::stdout().flush();
}

fn name10(s: &str) -> mavlink::types::CharArray<10> {
    let mut b = [0u8; 10];
    let n = s.len().min(10);
    b[..n].copy_from_slice(&s.as_bytes()[..n]);
    b.into()
}

/// A command with its parameters as floats, whether it came as
/// COMMAND_LONG or COMMAND_INT (x, y as given, z as param7).
struct Cmd {
    command: MavCmd,
    p: [f32; 7],
}

impl Service {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.system_id.into(),
            component_id: 1,
            sequence: 0,
        }
    }

    fn param(&self, name: &str) -> f32 {
        self.params.get(name).unwrap_or_else(|| {
            tracing::error!("parameter {name} missing from the table");
            0.0
        })
    }

    fn to_gcs(&self, msg: &MavMessage) {
        for l in &self.gcs_links {
            if let Err(e) = self.hub.send(Target::Link(*l), self.header(), msg) {
                tracing::debug!("gcs send: {e}");
            }
        }
    }

    fn to_fc(&self, msg: &MavMessage) {
        let h = MavHeader {
            system_id: self.system_id.into(),
            component_id: COMPANION_COMPONENT,
            sequence: 0,
        };
        if let Err(e) = self.hub.send(Target::Link(self.fc_link), h, msg) {
            tracing::debug!("fc send: {e}");
        }
    }

    fn deliver<E>(&self, out: &Output<E>) {
        for o in &out.send {
            if let Err(e) = self
                .hub
                .send(Target::Peer(o.to.peer), self.header(), &o.msg)
            {
                tracing::debug!("reply: {e}");
            }
        }
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        tracing::info!("STATUSTEXT {text}");
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for m in status_text(severity, text, self.text_id) {
            self.to_gcs(&m);
        }
    }

    // ---- streams -------------------------------------------------------

    fn init_streams(&mut self, now: Instant) {
        let fast = Duration::from_secs_f32(1.0 / self.param("TEL_RATE_HZ"));
        let slow = Duration::from_secs(1);
        for (id, d) in [
            (HEARTBEAT_ID, slow),
            (SYS_STATUS_ID, slow),
            (EXTENDED_SYS_STATE_ID, slow),
            (MISSION_CURRENT_ID, slow),
            (CURRENT_MODE_ID, Duration::from_secs(2)),
            (ATTITUDE_ID, fast),
            (LOCAL_POSITION_ID, fast),
            (POSITION_TARGET_ID, fast),
            (NAMED_VALUE_FLOAT_ID, fast),
        ]
        .into_iter()
        .chain(telemetry::STREAMS)
        {
            self.streams.insert(
                id,
                Stream {
                    interval: Some(d),
                    next: now,
                    default: d,
                },
            );
        }
    }

    fn stream_message(&self, id: u32) -> Vec<MavMessage> {
        let t_ms = self.fc_time_ms();
        match id {
            HEARTBEAT_ID => vec![self.heartbeat()],
            SYS_STATUS_ID => vec![self.sys_status()],
            EXTENDED_SYS_STATE_ID => {
                vec![MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: self.landed_state(),
                })]
            }
            MISSION_CURRENT_ID => vec![self.mission_current()],
            CURRENT_MODE_ID => vec![self.current_mode()],
            ATTITUDE_ID => self
                .fc
                .attitude
                .as_ref()
                .map(|(a, _)| MavMessage::ATTITUDE(a.clone()))
                .into_iter()
                .collect(),
            LOCAL_POSITION_ID => self
                .fc
                .position
                .as_ref()
                .map(|(p, _)| MavMessage::LOCAL_POSITION_NED(p.clone()))
                .into_iter()
                .collect(),
            POSITION_TARGET_ID => self
                .target
                .map(|(t, p, v, a, _)| {
                    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                        time_boot_ms: (t * 1000.0) as u32,
                        x: p.x as f32,
                        y: p.y as f32,
                        z: p.z as f32,
                        vx: v.x as f32,
                        vy: v.y as f32,
                        vz: v.z as f32,
                        afx: a.x as f32,
                        afy: a.y as f32,
                        afz: a.z as f32,
                        yaw: self.reference.as_ref().map_or(0.0, |r| r.traj.yaw as f32),
                        yaw_rate: 0.0,
                        type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    })
                })
                .into_iter()
                .collect(),
            NAMED_VALUE_FLOAT_ID => {
                let mut v = Vec::new();
                if let Some((arm, _, t)) = self.fc.arm {
                    v.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                        time_boot_ms: t,
                        value: arm as f32,
                        name: name10("ARM_LEN"),
                    }));
                }
                if let Some((_, _, _, _, arm)) = self.target {
                    v.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                        time_boot_ms: t_ms,
                        value: arm as f32,
                        name: name10("ARM_LEN_SP"),
                    }));
                }
                v
            }
            _ => self.telemetry_message(id),
        }
    }

    fn heartbeat(&self) -> MavMessage {
        // Every mode shown is one of PX4's AUTO modes (`px4_mode`): PX4
        // sets these flags for them.
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.mode.armed() {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let status = if self.gcs_lost || self.fc.stale_reported {
            MavState::MAV_STATE_CRITICAL
        } else if self.mode.flying() {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.px4_mode().custom_mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }

    fn landed_state(&self) -> MavLandedState {
        match self.mode {
            FlightMode::Standby | FlightMode::Armed => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            FlightMode::Takeoff if self.fc_pos().is_some_and(|p| p.z > -0.1) => {
                MavLandedState::MAV_LANDED_STATE_TAKEOFF
            }
            FlightMode::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
            _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    fn autopilot_version(&self) -> MavMessage {
        let v = |s: &str| s.parse::<u32>().unwrap_or(0);
        let version = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
            | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
            | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
            | 0xff; // FIRMWARE_VERSION_TYPE_OFFICIAL
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
            flight_sw_version: version,
            middleware_sw_version: version,
            uid: 0x6d6f_7270_686c_6e6b, // "morphlnk"
            ..Default::default()
        })
    }

    fn on_tick(&mut self) {
        let now = Instant::now();
        let due: Vec<u32> = self
            .streams
            .iter()
            .filter(|(_, s)| s.interval.is_some() && s.next <= now)
            .map(|(id, _)| *id)
            .collect();
        for id in due {
            for m in self.stream_message(id) {
                self.to_gcs(&m);
            }
            if let Some(s) = self.streams.get_mut(&id) {
                let iv = s.interval.unwrap_or(s.default);
                s.next += iv;
                if s.next < now {
                    s.next = now + iv;
                }
            }
        }
        let out = self.mp.poll(self.now());
        self.deliver(&out);
        self.mission_events(out.events);
        self.failsafes(now);
        self.announce_mode_change();
    }

    fn failsafes(&mut self, now: Instant) {
        self.fs_tick();
        let gcs_timeout = Duration::from_secs_f32(self.param("FS_GCS_TIMEOUT"));
        if let Some(at) = self.gcs_heartbeat {
            if now.duration_since(at) > gcs_timeout && !self.gcs_lost {
                self.gcs_lost = true;
                if self.mode.flying() {
                    let act = self.param("FS_GCS_ACT");
                    if act == params::FS_HOLD {
                        self.text(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe: GCS lost, holding",
                        );
                        self.hold_here();
                    } else if act == params::FS_RTL {
                        self.text(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe: GCS lost, returning",
                        );
                        let _ = self.return_to_launch();
                    } else {
                        self.text(MavSeverity::MAV_SEVERITY_WARNING, "GCS lost, continuing");
                    }
                } else {
                    self.text(MavSeverity::MAV_SEVERITY_WARNING, "GCS lost");
                }
            }
        }
    }

    // ---- ground stations ---------------------------------------------

    fn on_gcs(&mut self, ev: LinkEvent) {
        if !self.admit(&ev) {
            return;
        }
        let from = Remote::of(&ev);
        let now = self.now();
        let msg = match &ev.msg {
            Ok(m) => m,
            Err(raw) => {
                if let Some(c) = RawCommand::of(raw) {
                    if c.target_system == self.system_id || c.target_system == 0 {
                        let hdr = MavHeader {
                            sequence: self.hub.next_sequence(ev.link).unwrap_or(0),
                            ..self.header()
                        };
                        let frame = raw_command_ack(hdr, c.command, 3, from);
                        let _ = self.hub.send_raw(Target::Peer(ev.peer), &frame);
                        let why = format!("command {} not supported", c.command);
                        self.tell_sender(&ev, raw.msg_id, &why);
                        return;
                    }
                }
                let out = self.mp.handle_unparsed(now, from, raw);
                self.deliver(&out);
                self.mission_events(out.events);
                return;
            }
        };
        match msg {
            MavMessage::HEARTBEAT(_) => {
                self.gcs_heartbeat = Some(Instant::now());
                if self.gcs_lost {
                    self.gcs_lost = false;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "GCS link regained");
                }
            }
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_PARTIAL_LIST(_)
            | MavMessage::MISSION_WRITE_PARTIAL_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_SET_CURRENT(_) => {
                let out = self.mp.handle(now, from, msg);
                self.deliver(&out);
                self.mission_events(out.events);
            }
            MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_) => {
                let out = self.params.handle(from, msg);
                self.deliver(&out);
                for e in out.events {
                    match e {
                        ParamEvent::Changed { name, value } => self.param_changed(&name, value),
                        ParamEvent::SaveFailed { reason } => self.text(
                            MavSeverity::MAV_SEVERITY_ERROR,
                            &format!("parameters not saved: {reason}"),
                        ),
                        ParamEvent::Refused { .. } => {}
                    }
                }
            }
            MavMessage::SET_MODE(m) if m.target_system == self.system_id => {
                self.set_mode_message(m.base_mode, m.custom_mode)
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let check = self.dedup.check_long(now, from, ev.header.sequence, c);
                let cmd = Cmd {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                };
                self.command(ev.peer, from, check, cmd);
            }
            MavMessage::COMMAND_INT(c) if self.for_us(c.target_system, c.target_component) => {
                let check = self.dedup.check_int(now, from, c);
                let cmd = Cmd {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                    ],
                };
                self.command(ev.peer, from, check, cmd);
            }
            // Routed to the service but not handled: refused, never
            // passed on (see `route`).
            _ => self.refuse_unhandled(&ev),
        }
    }

    fn for_us(&self, sys: u8, comp: u8) -> bool {
        (sys == self.system_id || sys == 0) && (comp == 1 || comp == 0)
    }

    fn param_changed(&mut self, name: &str, value: f32) {
        if name == "TEL_RATE_HZ" {
            let d = Duration::from_secs_f32(1.0 / value);
            for id in [
                ATTITUDE_ID,
                LOCAL_POSITION_ID,
                POSITION_TARGET_ID,
                NAMED_VALUE_FLOAT_ID,
            ] {
                if let Some(s) = self.streams.get_mut(&id) {
                    s.default = d;
                    s.interval = Some(d);
                }
            }
        }
        self.apply_access_params();
        // Planner parameters apply to the next upload, controller ones at
        // the next arming (a running controller is not rebuilt mid-flight).
    }

    fn command(&mut self, peer: crate::link::PeerId, from: Remote, check: CommandCheck, cmd: Cmd) {
        let ack = match check {
            CommandCheck::InProgress => return,
            CommandCheck::Repeat(ack) => ack,
            CommandCheck::Execute => {
                let texts = self.text_id;
                let result = match self.check_command(&cmd) {
                    Ok(()) => self.execute(from, &cmd),
                    Err(why) => {
                        let text = format!("{:?} refused: {why}", cmd.command);
                        self.text(MavSeverity::MAV_SEVERITY_WARNING, &text);
                        MavResult::MAV_RESULT_DENIED
                    }
                };
                self.explain(&cmd, result, texts);
                let ack = COMMAND_ACK_DATA {
                    command: cmd.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from.system_id,
                    target_component: from.component_id,
                };
                self.dedup.record(from, ack.clone());
                ack
            }
        };
        let _ = self.hub.send(
            Target::Peer(peer),
            self.header(),
            &MavMessage::COMMAND_ACK(ack),
        );
        for (p, m) in std::mem::take(&mut self.after_ack) {
            let _ = self.hub.send(Target::Peer(p), self.header(), &m);
        }
    }

    fn execute(&mut self, from: Remote, cmd: &Cmd) -> MavResult {
        let p = cmd.p;
        let r: Result<(), Refusal> = match cmd.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] == 1.0 {
                    self.arm()
                } else if p[0] == 0.0 {
                    self.disarm(p[1] == FORCE_DISARM)
                } else {
                    return MavResult::MAV_RESULT_DENIED;
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(p[6]),
            MavCmd::MAV_CMD_MISSION_START => self.mission_start(p[0]),
            MavCmd::MAV_CMD_NAV_LAND => self.land(),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.return_to_launch(),
            MavCmd::MAV_CMD_DO_SET_MODE => {
                return self.mode_command(ModeRequest::of_command(p[0], p[1], p[2]))
            }
            MavCmd::MAV_CMD_DO_SET_STANDARD_MODE => return self.standard_mode_command(p[0]),
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if self.mode == FlightMode::Mission {
                    Err(Refusal::Other(
                        "cannot jump inside the trajectory being flown".into(),
                    ))
                } else if p[0] >= 0.0 && self.mp.set_current(p[0] as u16) {
                    let m = self.mission_current();
                    self.to_gcs(&m);
                    Ok(())
                } else if p[0] >= 0.0 && self.mp.current() == p[0] as u16 {
                    Ok(())
                } else {
                    return MavResult::MAV_RESULT_DENIED;
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                let msgs = if id == AUTOPILOT_VERSION_ID {
                    vec![self.autopilot_version()]
                } else if id == AVAILABLE_MODES_ID {
                    modes::available_modes(p[1])
                } else if id == HOME_POSITION_ID {
                    match self.home_position() {
                        Some(m) => vec![m],
                        None => return MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    }
                } else {
                    self.stream_message(id)
                };
                if msgs.is_empty() {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                // Sent after the COMMAND_ACK, the order senders expect.
                self.after_ack
                    .extend(msgs.into_iter().map(|m| (from.peer, m)));
                Ok(())
            }
            MavCmd::MAV_CMD_GET_HOME_POSITION => {
                let Some(m) = self.home_position() else {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                };
                self.after_ack.push((from.peer, m));
                Ok(())
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let m = self.autopilot_version();
                self.after_ack.push((from.peer, m));
                Ok(())
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let Some(s) = self.streams.get_mut(&id) else {
                    return MavResult::MAV_RESULT_DENIED;
                };
                s.interval = if p[1] < 0.0 {
                    None
                } else if p[1] == 0.0 {
                    Some(s.default)
                } else {
                    Some(Duration::from_micros(p[1] as u64))
                };
                s.next = Instant::now();
                Ok(())
            }
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        match r {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(e) => {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{:?} refused: {e}", cmd.command),
                );
                if matches!(e, Refusal::Already(_)) {
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
        }
    }

    // ---- commander transitions ----------------------------------------

    fn fc_fresh(&self) -> bool {
        let t = Duration::from_secs_f32(self.param("FS_FC_TIMEOUT").max(0.5));
        let fresh = |at: Instant| at.elapsed() <= t;
        self.fc.attitude.as_ref().is_some_and(|(_, at)| fresh(*at))
            && self.fc.position.as_ref().is_some_and(|(_, at)| fresh(*at))
            && self.fc.arm.is_some()
    }

    fn fc_pos(&self) -> Option<Vector3<f64>> {
        self.fc
            .position
            .as_ref()
            .map(|(p, _)| Vector3::new(p.x as f64, p.y as f64, p.z as f64))
    }

    fn fc_time(&self) -> f64 {
        self.fc
            .attitude
            .as_ref()
            .map_or(0.0, |(a, _)| a.time_boot_ms as f64 / 1000.0)
    }

    fn current_arm(&self) -> f64 {
        self.fc.arm.map_or(self.vehicle.arm.nominal, |a| a.0)
    }

    fn build_controller(&mut self) -> Result<(), ControlError> {
        let mode = if self.param("MPC_MODE") >= 1.0 {
            OutputMode::Attitude
        } else {
            OutputMode::Direct
        };
        let cfg = ControlConfig {
            position_rate_hz: self.param("MPC_POS_HZ") as f64,
            attitude_rate_hz: self.param("MPC_ATT_HZ") as f64,
            ny: self.param("MPC_NY") as usize,
            nu: self.param("MPC_NU") as usize,
            mode,
            ..ControlConfig::default()
        };
        self.controller = Some(Controller::new(&self.vehicle, cfg)?);
        self.output_mode = mode;
        Ok(())
    }

    fn arm(&mut self) -> Result<(), Refusal> {
        if self.mode.armed() {
            return Ok(());
        }
        if !self.fc_fresh() {
            return Err(Refusal::NoFcState);
        }
        self.build_controller()
            .map_err(|e| Refusal::Other(format!("controller: {e}")))?;
        self.to_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
        self.fs_armed();
        self.mode = FlightMode::Armed;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Armed");
        Ok(())
    }

    fn disarm(&mut self, force: bool) -> Result<(), Refusal> {
        // On the ground a disarm always works, whatever the mode says, and
        // is forced: the FC's own land detector may not agree yet (a hover
        // a centimetre up).
        let on_ground = self.mode.flying() && self.fs.land.on_ground();
        if self.mode.flying() && !force && !on_ground {
            return Err(Refusal::InFlight);
        }
        let p2 = if force || on_ground {
            FORCE_DISARM
        } else {
            0.0
        };
        self.to_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, p2));
        self.mode = FlightMode::Standby;
        self.reference = None;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed");
        Ok(())
    }

    fn fly(&mut self, mode: FlightMode, traj: Trajectory, offset: f64, after: After) {
        self.mode = mode;
        self.reference = Some(Reference {
            traj: Arc::new(traj),
            offset,
            after,
        });
    }

    /// Fly to `target`, the arm going to `arm` on the way.
    fn takeoff_to(&mut self, target: Vector3<f64>, arm: f64, after: After) -> Result<(), Refusal> {
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let t = self.fc_time();
        let v = self.param("TKO_SPEED") as f64;
        let arms = [self.current_arm(), arm];
        let traj = smooth_move_morph(t, pos, target, arms, self.vehicle.arm.rate_max, 0.0, v);
        self.fly(FlightMode::Takeoff, traj, 0.0, after);
        Ok(())
    }

    fn takeoff(&mut self, alt: f32) -> Result<(), Refusal> {
        match self.mode {
            FlightMode::Standby => return Err(Refusal::NotArmed),
            FlightMode::Armed => {}
            m => return Err(Refusal::Already(m.name())),
        }
        let alt = if alt.is_finite() && alt > 0.0 {
            alt as f64
        } else {
            self.param("TKO_ALT") as f64
        };
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let arm = self.current_arm();
        self.takeoff_to(Vector3::new(pos.x, pos.y, -alt), arm, After::Hold)?;
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("Taking off to {alt:.1} m"),
        );
        Ok(())
    }

    /// MISSION_START: `first_item` (param1) ≥ 1 starts at that item, as
    /// DO_SET_MISSION_CURRENT then start would; 0 (or NaN, unset) at the
    /// current item. Flies to the start leg's start point, then its plan.
    fn mission_start(&mut self, first_item: f32) -> Result<(), Refusal> {
        let planned = self.planned.clone().ok_or(Refusal::NoPlan)?;
        let n_items = self.mp.mission().len();
        let item = if first_item == 0.0 || first_item.is_nan() {
            None
        } else if first_item >= 1.0 && first_item.fract() == 0.0 && (first_item as usize) < n_items
        {
            Some(first_item as u16)
        } else {
            return Err(Refusal::Other(format!(
                "first item {first_item} is not in the mission (items 0..{})",
                n_items.saturating_sub(1)
            )));
        };
        // The leg that flies to (or after) the item; the current item may
        // lie past the last leg (a landing that ended the mission): from
        // the start then.
        let leg = planned
            .plan
            .legs
            .iter()
            .position(|l| l.item >= item.unwrap_or(self.mp.current()));
        let leg = match (leg, item) {
            (Some(l), _) => l,
            (None, None) => 0,
            (None, Some(i)) => {
                return Err(Refusal::Other(format!("item {i} has no leg to fly")));
            }
        };
        match self.mode {
            FlightMode::Standby => return Err(Refusal::NotArmed),
            FlightMode::Mission => return Err(Refusal::Already("in mission")),
            _ => {}
        }
        // The move to the start begins at rest where the vehicle is: begun
        // at speed (just after a hold from mission speed) it overshoots by
        // metres and trips FS_TRACK_ERR. Refused until the vehicle is still.
        let speed = self.fc.position.as_ref().map_or(0.0, |(p, _)| {
            Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64).norm()
        });
        if speed > MAX_START_SPEED {
            return Err(Refusal::Other(format!(
                "moving at {speed:.1} m/s: start the mission once stopped in hold"
            )));
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        // A take-off-only mission has no leg: its plan is a hover at the start.
        let lp = planned.plan.legs.get(leg).copied();
        let start = match lp {
            Some(lp) if leg > 0 => lp.from,
            _ => planned.plan.trajectory.position(0.0),
        };
        let xy = ((start.x - pos.x).powi(2) + (start.y - pos.y).powi(2)).sqrt();
        if self.mode == FlightMode::Armed && xy > 1.0 {
            return Err(Refusal::Other(format!(
                "mission starts {xy:.1} m from the vehicle: move it under the start first"
            )));
        }
        // The arm the plan has there (a corridor leg needs a short one).
        let arm = planned
            .plan
            .trajectory
            .arm(lp.filter(|_| leg > 0).map_or(0.0, |l| l.t_start));
        self.start_id += 1;
        let id = self.start_id;
        self.takeoff_to(start, arm, After::Mission { id })?;
        // Only a plan made from hover can be entered from rest, and only at
        // its start: any other start is planned again, from hover there.
        let s0 = replan::state_at(&planned.plan.trajectory, 0.0);
        let at_rest = leg == 0 && s0.vel.norm() < 1e-6 && s0.acc.norm() < 1e-6;
        let plan = if at_rest {
            Some(planned.clone())
        } else {
            let job = PlanJob {
                items: planned.mission.items.clone(),
                start: PlanStart::Resume {
                    id,
                    leg,
                    state: StartState::hover(start, arm),
                },
                attempt: 0,
            };
            self.spawn_plan(job, planned.mission.home, planned.cfg.clone());
            None
        };
        self.starting = Some(Starting { id, plan });
        let item = lp.map_or(self.mp.current(), |l| l.item);
        if self.mp.set_current(item) {
            let m = self.mission_current();
            self.to_gcs(&m);
        }
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            "Mission: to the start point",
        );
        Ok(())
    }

    /// Fly the plan `p` from its t = 0 at FC time `t` (the vehicle hovers
    /// at its start).
    fn start_plan(&mut self, p: Arc<Planned>, t: f64) {
        self.starting = None;
        self.next_leg = 0;
        self.fly(
            FlightMode::Mission,
            p.plan.trajectory.clone(),
            t,
            After::Hold,
        );
        self.active = Some(p);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission started");
    }

    /// The plan of a mission start at a later leg is in: flown once the
    /// vehicle is at the start point; a failure aborts the start (hold).
    fn on_resume_planned(&mut self, id: u64, res: PlanResult) {
        let waiting = self.starting.as_ref().is_some_and(|s| s.id == id)
            && self
                .reference
                .as_ref()
                .is_some_and(|r| r.after == After::Mission { id });
        if !waiting {
            tracing::info!("plan for mission start {id} no longer wanted");
            return;
        }
        match res {
            Ok(p) => {
                if let Some(s) = self.starting.as_mut() {
                    s.plan = Some(p);
                }
            }
            Err((_, reason)) => {
                self.starting = None;
                self.hold_here();
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mission start aborted, holding: {reason}"),
                );
            }
        }
    }

    fn land(&mut self) -> Result<(), Refusal> {
        if !self.mode.flying() {
            return Err(Refusal::NotFlying);
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        self.land_from(pos);
        Ok(())
    }

    fn land_from(&mut self, pos: Vector3<f64>) {
        let v = self.param("LND_SPEED") as f64;
        // A vehicle on the move brakes to rest first (failsafe landings).
        let mut traj = self
            .brake_here()
            .filter(|b| b.eval(b.start_time(), 1).norm() > 0.2)
            .unwrap_or(Trajectory {
                segments: Vec::new(),
                yaw: 0.0,
            });
        let (t, pos) = match traj.segments.is_empty() {
            true => (self.fc_time(), pos),
            false => (traj.end_time(), traj.position(traj.end_time())),
        };
        // Aim a little below the ground so the vehicle settles onto it.
        let ground = Vector3::new(pos.x, pos.y, 0.05);
        let down = smooth_move(t, pos, ground, self.current_arm(), traj.yaw, v);
        traj.segments.extend(down.segments);
        self.fly(FlightMode::Land, traj, 0.0, After::Disarm);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing");
    }

    fn return_to_launch(&mut self) -> Result<(), Refusal> {
        if !self.mode.flying() {
            return Err(Refusal::NotFlying);
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let t = self.fc_time();
        let v = self.param("TKO_SPEED") as f64;
        let traj = smooth_move(
            t,
            pos,
            Vector3::new(0.0, 0.0, pos.z.min(-0.5)),
            self.current_arm(),
            0.0,
            v,
        );
        self.fly(FlightMode::ReturnToLaunch, traj, 0.0, After::Land);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Returning to launch");
        Ok(())
    }

    /// Brake to a hover (bounded tilt) from the state as it is: the
    /// operator's HOLD and every failsafe hold.
    fn hold_here(&mut self) {
        let Some(traj) = self.brake_here() else {
            return;
        };
        self.fly(FlightMode::Hold, traj, 0.0, After::Hold);
    }

    /// A move that ends in hold has ended.
    fn settle_hold(&mut self) {
        if self.mode != FlightMode::Hold {
            self.mode = FlightMode::Hold;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "Holding");
        }
    }

    // ---- missions -------------------------------------------------------

    fn mission_events(&mut self, events: Vec<MissionEvent>) {
        for e in events {
            match e {
                MissionEvent::UploadComplete { items, .. } => self.plan_upload(items, 0),
                MissionEvent::MissionCleared { .. } => {
                    self.planned = None;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission cleared");
                }
                MissionEvent::UploadFailed { reason, .. } => {
                    tracing::info!("upload failed: {reason}");
                }
                MissionEvent::MissionReplaced { .. } | MissionEvent::CurrentChanged { .. } => {}
            }
        }
    }

    /// Plan an upload for the flight as it is now: in mission, from the
    /// reference state a margin ahead (where the new plan will take over);
    /// otherwise from the mission's own start in hover.
    fn plan_upload(&mut self, items: Vec<MissionItem>, attempt: u32) {
        let start = match (&self.reference, self.mode) {
            (Some(r), FlightMode::Mission) if self.active.is_some() => {
                let at = self.fc_time() + replan::margin(self.plan_wall_s, self.fc_rate, attempt);
                PlanStart::InFlight {
                    traj: r.traj.clone(),
                    at,
                    state: replan::state_at(&r.traj, at - r.offset),
                }
            }
            _ => PlanStart::Hover,
        };
        let job = PlanJob {
            items,
            start,
            attempt,
        };
        let home = match self.home.get() {
            Some(h) => h,
            None if home::needs_home(&job.items) => {
                self.finish(Err((
                    MavMissionResult::MAV_MISSION_DENIED,
                    "mission refused: global frames need home, not known yet \
                     (no global position from the FC; or give --home)"
                        .into(),
                )));
                return;
            }
            // Local frames only: home is not used.
            None => GeoPoint::DEFAULT_HOME,
        };
        let cfg = PlannerConfig {
            mu_r: self.param("PLN_MU_R") as f64,
            mu_l: self.param("PLN_MU_L") as f64,
            degree: self.param("PLN_DEGREE") as usize,
            ..PlannerConfig::default()
        };
        self.replan_pending = matches!(job.start, PlanStart::InFlight { .. });
        self.spawn_plan(job, home, cfg);
    }

    /// Plan `job` on the blocking pool (a long solve never stalls the
    /// control loop); the result comes back to [`Self::on_planned`].
    fn spawn_plan(&self, job: PlanJob, home: GeoPoint, cfg: PlannerConfig) {
        let vehicle = self.vehicle.clone();
        let tx = self.plan_tx.clone();
        tokio::task::spawn_blocking(move || {
            // Planning takes up to a second of CPU: under --rt-priority it
            // must not hold a core ahead of the control cycle.
            morphlink_sim::realtime::set_normal();
            let (from, first_leg) = match &job.start {
                PlanStart::Hover => (None, 0),
                PlanStart::InFlight { state, .. } => (Some(*state), 0),
                PlanStart::Resume { state, leg, .. } => (Some(*state), *leg),
            };
            let res = validate_and_plan(&vehicle, &job.items, home, &cfg, from.as_ref(), first_leg);
            let _ = tx.blocking_send(PlanDone { job, res });
        });
    }

    fn on_planned(&mut self, done: PlanDone) {
        let PlanDone { job, res } = done;
        if let Ok(p) = &res {
            self.plan_wall_s = p.plan.stats.plan_time_ms / 1000.0;
        }
        // Not an upload: nothing to acknowledge, no re-planning pending.
        if let PlanStart::Resume { id, .. } = job.start {
            self.on_resume_planned(id, res);
            return;
        }
        self.replan_pending = false;
        // Does the result still fit the flight? A hover plan does unless a
        // mission started meanwhile; an in-flight one only while the same
        // reference is flown and its take-over time is still ahead.
        let in_mission = self.mode == FlightMode::Mission && self.active.is_some();
        let fits = match &job.start {
            PlanStart::Hover => !in_mission,
            PlanStart::Resume { .. } => false,
            PlanStart::InFlight { traj, at, .. } => {
                in_mission
                    && self
                        .reference
                        .as_ref()
                        .is_some_and(|r| Arc::ptr_eq(&r.traj, traj))
                    && self.fc_time() < *at
            }
        };
        // A refusal stands whatever the flight does; a plan that no longer
        // fits is made again for the flight as it is now.
        if res.is_ok() && !fits {
            if job.attempt + 1 < replan::MAX_ATTEMPTS {
                tracing::info!("plan result too late for the flight, planning again");
                self.plan_upload(job.items, job.attempt + 1);
                return;
            }
            let res = Err((
                MavMissionResult::MAV_MISSION_ERROR,
                format!(
                    "mission refused: not planned in time to take over (after {} tries)",
                    replan::MAX_ATTEMPTS
                ),
            ));
            self.finish(res);
            return;
        }
        let takeover = match (&res, &job.start) {
            (Ok(p), PlanStart::InFlight { at, .. }) => Some((p.clone(), *at)),
            _ => None,
        };
        self.finish(res);
        if let Some((p, at)) = takeover {
            self.take_over(p, at);
        }
    }

    /// Answer the upload (MISSION_ACK, STATUSTEXT) and hold its mission.
    fn finish(&mut self, res: PlanResult) {
        let decision = res.as_ref().map(|_| ()).map_err(|e| e.clone());
        match self.mp.finish_upload(decision) {
            Ok(out) => {
                self.deliver(&out);
                self.mission_events(out.events);
            }
            Err(e) => {
                tracing::warn!("plan result without an upload: {e}");
                return;
            }
        }
        if let Ok(p) = res {
            let text = format!(
                "legs {}, {:.1} s, min arm {:.3} m, planned in {:.0} ms",
                p.plan.legs.len(),
                p.plan.duration(),
                p.plan.report.arm_range.0,
                p.plan.stats.plan_time_ms
            );
            self.text(MavSeverity::MAV_SEVERITY_INFO, &text);
            // Items accepted that do nothing here (DO_SET_SERVO …): said once.
            for w in &p.mission.warnings {
                tracing::warn!("mission {w}");
                self.text(MavSeverity::MAV_SEVERITY_WARNING, &w.to_string());
            }
            self.planned = Some(p);
        }
    }

    /// The plan `p` (t = 0 at FC time `at`, started from the reference state
    /// there) takes over the mission being flown: the reference becomes
    /// the old one up to `at`, then `p`'s.
    fn take_over(&mut self, p: Arc<Planned>, at: f64) {
        let Some(old) = self.reference.clone() else {
            return;
        };
        let now = self.fc_time() - at;
        let traj = replan::splice(&old.traj, at - old.offset, now, &p.plan.trajectory);
        self.reference = Some(Reference {
            traj: Arc::new(traj),
            offset: at,
            after: After::Hold,
        });
        if let Some(first) = p.plan.legs.first() {
            if self.mp.set_current(first.item) {
                let m = self.mission_current();
                self.to_gcs(&m);
            }
        }
        self.active = Some(p);
        self.next_leg = 0;
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("New mission takes over in {:.1} s", -now),
        );
    }

    // ---- flight controller --------------------------------------------

    fn on_fc(&mut self, ev: LinkEvent) {
        let msg = match &ev.msg {
            Ok(m) => m,
            Err(raw) => {
                if fc_forward::passes(raw.msg_id) {
                    self.forward_to_gcs(&ev.raw);
                }
                return;
            }
        };
        self.sensors.on_fc(msg, Instant::now());
        match msg {
            MavMessage::HEARTBEAT(h) => {
                let armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if self.fc.armed && !armed && self.mode.armed() {
                    self.mode = FlightMode::Standby;
                    self.reference = None;
                    // Reported with the next state (where the vehicle is).
                    self.fs.fc_disarmed = true;
                }
                self.fc.armed = armed;
                self.fs_on_fc_heartbeat(h, armed);
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.fc.position = Some((p.clone(), Instant::now()));
                let learnt = self.home.on_local(p);
                self.home_learnt(learnt);
            }
            // Not forwarded: the service streams its own (`fc_forward`).
            MavMessage::HOME_POSITION(h) => {
                let learnt = self.home.on_home_position(h);
                self.home_learnt(learnt);
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                let learnt = self.home.on_global(g);
                self.home_learnt(learnt);
                self.forward_rate_limited(msg, &ev.raw);
            }
            MavMessage::NAMED_VALUE_FLOAT(n) if &n.name[..7] == b"ARM_LEN" => {
                let l = n.value as f64;
                let rate = match self.fc.arm {
                    Some((l0, _, t0)) if n.time_boot_ms > t0 => {
                        (l - l0) / ((n.time_boot_ms - t0) as f64 / 1000.0)
                    }
                    Some((_, r0, _)) => r0,
                    None => 0.0,
                };
                self.fc.arm = Some((l, rate, n.time_boot_ms));
            }
            MavMessage::ATTITUDE(a) => {
                self.fc.attitude = Some((a.clone(), Instant::now()));
                self.fs_on_attitude(a);
                self.filter_step(a);
                self.track_fc_clock(a.time_boot_ms);
                self.fs_land_check(a);
                self.control_step(a);
            }
            // ACKs of the service's own commands stop here; others answer
            // a ground station's command that was passed to the FC.
            MavMessage::COMMAND_ACK(a) => {
                if a.target_component != COMPANION_COMPONENT {
                    self.forward_to_gcs(&ev.raw);
                } else if a.result != MavResult::MAV_RESULT_ACCEPTED {
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("FC refused {:?}: {:?}", a.command, a.result),
                    );
                }
            }
            MavMessage::STATUSTEXT(t) => self.forward_fc_text(t),
            other if fc_forward::passes(mavlink::Message::message_id(other)) => {
                self.forward_rate_limited(other, &ev.raw)
            }
            _ => {}
        }
    }

    /// FC streams are passed on at most at the telemetry rate (a lockstep
    /// SITL runs many times faster than real time).
    fn forward_rate_limited(&mut self, msg: &MavMessage, raw: &[u8]) {
        let id = mavlink::Message::message_id(msg);
        let min = Duration::from_secs_f32(1.0 / self.param("TEL_RATE_HZ"));
        let now = Instant::now();
        if self
            .forwarded
            .get(&id)
            .is_none_or(|at| now.duration_since(*at) >= min)
        {
            self.forwarded.insert(id, now);
            self.forward_to_gcs(raw);
        }
    }

    /// Tell the ground stations about a home learnt from the FC.
    fn home_learnt(&mut self, learnt: Option<GeoPoint>) {
        let Some(h) = learnt else { return };
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!(
                "Home from the FC: {:.7}, {:.7}, {:.1} m",
                h.lat, h.lon, h.alt
            ),
        );
        if let Some(m) = self.home_position() {
            self.to_gcs(&m);
        }
    }

    /// HOME_POSITION for the ground stations: home is the local NED origin.
    fn home_position(&self) -> Option<MavMessage> {
        let h = self.home.get()?;
        Some(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: (h.lat * 1e7).round() as i32,
            longitude: (h.lon * 1e7).round() as i32,
            altitude: (h.alt * 1e3).round() as i32,
            q: [1.0, 0.0, 0.0, 0.0],
            time_usec: self.now().as_micros() as u64,
            ..Default::default()
        }))
    }

    /// Measure how fast FC time runs against the wall clock.
    fn track_fc_clock(&mut self, time_boot_ms: u32) {
        let (t, now) = (time_boot_ms as f64 / 1000.0, Instant::now());
        match self.fc_clock {
            Some((t0, w0)) if now.duration_since(w0) >= Duration::from_secs(1) => {
                let rate = (t - t0) / now.duration_since(w0).as_secs_f64();
                if rate.is_finite() && rate > 0.0 {
                    self.fc_rate = rate;
                }
                self.fc_clock = Some((t, now));
            }
            Some((t0, _)) if t < t0 => self.fc_clock = Some((t, now)),
            Some(_) => {}
            None => self.fc_clock = Some((t, now)),
        }
    }

    fn forward_to_gcs(&self, raw: &[u8]) {
        for l in &self.gcs_links {
            let _ = self.hub.send_raw(Target::Link(*l), raw);
        }
    }

    /// Advance the complementary filter to this ATTITUDE: integrate the
    /// latest velocity and these body rates, then pull toward the measured
    /// attitude and, when a new LOCAL_POSITION_NED came, toward it
    /// (extrapolated to now with its velocity). The FC's messages carry
    /// sensor noise a real autopilot's EKF would have removed.
    fn filter_step(&mut self, a: &ATTITUDE_DATA) {
        let tau = self.param("EST_TAU") as f64;
        let Some((p, _)) = self.fc.position.as_ref() else {
            return;
        };
        let att = UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64);
        let pos = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let vel = Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64);
        let rate = Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64);
        let (t, tp) = (a.time_boot_ms, p.time_boot_ms);
        let fix = pos + vel * ((t as f64 - tp as f64) / 1000.0);
        let usable = att.coords.iter().all(|v| v.is_finite())
            && [pos, vel, rate].iter().flatten().all(|v| v.is_finite());
        match self.fc.filter.as_mut() {
            // A gap, time running backwards (FC reboot) or non-finite
            // input restarts the filter at the measurement.
            Some((f, t0, tp0)) if usable && t > *t0 && t - *t0 <= 100 => {
                let dt = (t - *t0) as f64 / 1000.0;
                f.predict(&vel, &rate, dt);
                f.correct_attitude(&att, dt);
                if tp > *tp0 {
                    f.correct_position(&fix, (tp - *tp0) as f64 / 1000.0);
                    *tp0 = tp;
                }
                *t0 = t;
            }
            _ => self.fc.filter = Some((Complementary::new(fix, att, tau), t, tp)),
        }
    }

    fn estimate(&self, a: &ATTITUDE_DATA) -> Option<Estimate> {
        let (p, _) = self.fc.position.as_ref()?;
        let (arm, arm_rate, _) = self.fc.arm?;
        // Position older than the timeout (FC time) is not flown on.
        let age = (a.time_boot_ms as f64 - p.time_boot_ms as f64) / 1000.0;
        if age > self.param("FS_FC_TIMEOUT") as f64 {
            return None;
        }
        let (pos, attitude) = match &self.fc.filter {
            Some((f, t, _)) if *t == a.time_boot_ms => (f.pos, f.attitude),
            _ => (
                Vector3::new(p.x as f64, p.y as f64, p.z as f64),
                UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64),
            ),
        };
        Some(Estimate {
            t: a.time_boot_ms as f64 / 1000.0,
            pos,
            vel: Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64),
            attitude,
            body_rate: Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64),
            arm,
            arm_rate,
        })
    }

    /// One control period, on each FC ATTITUDE. Always answers (a setpoint
    /// or a lockstep tick) so a lockstep SITL keeps moving.
    fn control_step(&mut self, a: &ATTITUDE_DATA) {
        let t = a.time_boot_ms as f64 / 1000.0;
        let est = self.estimate(a);
        let flying = self.mode.flying();
        if let (true, Some(est), Some(r), Some(ctl)) = (
            flying,
            est,
            self.reference.clone(),
            self.controller.as_mut(),
        ) {
            let tr = t - r.offset;
            // The controller works in the reference's time base.
            let est = Estimate { t: tr, ..est };
            let out = ctl.step(&est, &r.traj, tr);
            let d = |k| {
                let v = r.traj.eval(tr, k);
                Vector3::new(v[0], v[1], v[2])
            };
            self.target = Some((t, d(0), d(1), d(2), r.traj.arm(tr)));
            if let Some(log) = self.flight_log.as_mut() {
                let (p, v) = (d(0), d(1));
                log.write(&flight_log::StepRecord {
                    t,
                    t_plan: tr,
                    mode: self.mode as u32,
                    leg: self
                        .active
                        .as_ref()
                        .filter(|_| self.mode == FlightMode::Mission)
                        .map(|p| p.first_leg + self.next_leg),
                    reference: ([p.x, p.y, p.z], [v.x, v.y, v.z], r.traj.arm(tr)),
                    estimate: &est,
                    output: &out,
                });
            }
            self.send_servo(a.time_boot_ms, out.servo_angle);
            match self.output_mode {
                OutputMode::Direct => {
                    let mut controls = [0f32; 8];
                    for (c, w) in controls.iter_mut().zip(out.motor_speed) {
                        *c = self.scaling.motor_to_control(w);
                    }
                    self.to_fc(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
                        SET_ACTUATOR_CONTROL_TARGET_DATA {
                            time_usec: a.time_boot_ms as u64 * 1000,
                            controls,
                            group_mlx: 0,
                            target_system: 1,
                            target_component: 1,
                        },
                    ));
                }
                OutputMode::Attitude => {
                    let q = out.attitude_target;
                    self.to_fc(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                        time_boot_ms: a.time_boot_ms,
                        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                        thrust: self.scaling.thrust_to_normalized(out.thrust),
                        target_system: 1,
                        target_component: 1,
                        type_mask: AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4),
                        ..Default::default()
                    }));
                }
            }
            // A vehicle far off its reference is not flying the plan:
            // land where it is rather than report progress it has not made.
            let err = (est.pos - d(0)).norm();
            if err > self.param("FS_TRACK_ERR") as f64 && self.mode != FlightMode::Land {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Failsafe: tracking error {err:.2} m, landing"),
                );
                self.land_from(est.pos);
                return;
            }
            self.progress(t, tr, &r, &est);
        } else {
            if flying && est.is_none() && !self.fc.stale_reported {
                // No position: stop commanding motion; the FC's own
                // failsafe takes over if this lasts.
                self.fc.stale_reported = true;
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: FC position stale, not commanding",
                );
            }
            // In flight the arm stays as it is (a corridor may need it short).
            if !flying {
                let servo = self.servo.static_angle(self.vehicle.arm.nominal);
                self.send_servo(a.time_boot_ms, servo);
            }
            self.to_fc(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: a.time_boot_ms,
                q: [1.0, 0.0, 0.0, 0.0],
                target_system: 1,
                target_component: 1,
                type_mask: AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4 | 64 | 128),
                ..Default::default()
            }));
        }
    }

    fn send_servo(&self, t_ms: u32, angle: f64) {
        let mut controls = [0f32; 8];
        controls[0] = self.scaling.servo_to_control(angle);
        self.to_fc(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
            SET_ACTUATOR_CONTROL_TARGET_DATA {
                time_usec: t_ms as u64 * 1000,
                controls,
                group_mlx: 2,
                target_system: 1,
                target_component: 1,
            },
        ));
    }

    /// Mission progress and the end of moves.
    fn progress(&mut self, t: f64, tr: f64, r: &Reference, est: &Estimate) {
        if self.mode == FlightMode::Mission {
            if let Some(p) = self.active.clone() {
                while let Some(leg) = p.plan.legs.get(self.next_leg) {
                    if tr < leg.t_end {
                        break;
                    }
                    self.to_gcs(&MavMessage::MISSION_ITEM_REACHED(
                        MISSION_ITEM_REACHED_DATA { seq: leg.item },
                    ));
                    self.next_leg += 1;
                    let next = p
                        .plan
                        .legs
                        .get(self.next_leg)
                        .map_or(leg.item + 1, |l| l.item);
                    if self.mp.set_current(next) {
                        let m = self.mission_current();
                        self.to_gcs(&m);
                    }
                }
                if tr >= r.traj.end_time() + SETTLE_S && !self.replan_pending {
                    use crate::mission::Ending;
                    match p.mission.ending {
                        Ending::Hover => {
                            self.mode = FlightMode::Hold;
                            self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete: holding");
                            // A MISSION_START now flies the mission again
                            // from its start (as on PX4 and ArduPilot), so
                            // that is the current item; DO_SET_MISSION_CURRENT
                            // or param1 can still choose another.
                            let first = self.planned.as_ref().and_then(|h| h.plan.legs.first());
                            if first.is_some_and(|l| self.mp.set_current(l.item)) {
                                let m = self.mission_current();
                                self.to_gcs(&m);
                            }
                        }
                        Ending::Land { .. } => {
                            self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete");
                            self.land_from(est.pos);
                        }
                        Ending::ReturnToLaunch { .. } => {
                            self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete");
                            let _ = self.return_to_launch();
                        }
                    }
                }
            }
            return;
        }
        if tr < r.traj.end_time() + SETTLE_S {
            return;
        }
        // The mission start this move leads to, if still under way: its
        // plan, or `None` while it is being made.
        let ready = match r.after {
            After::Mission { id } => self
                .starting
                .as_ref()
                .filter(|s| s.id == id)
                .map(|s| s.plan.clone()),
            _ => None,
        };
        match r.after {
            After::Hold => self.settle_hold(),
            // At the start point: fly the plan once it is in (the
            // reference holds the point meanwhile).
            After::Mission { .. } => match ready {
                Some(Some(p)) => self.start_plan(p, t),
                Some(None) => {}
                None => self.settle_hold(),
            },
            After::Land => self.land_from(est.pos),
            After::Disarm => {
                if est.pos.z > -0.1 && est.vel.norm() < 0.3 {
                    self.to_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0));
                    self.mode = FlightMode::Standby;
                    self.reference = None;
                    self.target = None;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Landed: disarmed");
                }
            }
        }
    }
}

fn fc_command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    crate::gcs::command::command_long(command, [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0], (1, 1), 0)
}

/// Validate an upload and plan it: `Ok` is the mission to hold, `Err` the
/// MISSION_ACK code and the STATUSTEXT naming the item and the reason.
/// `first_leg` > 0 plans only the legs from that one on (from `in_flight`,
/// a hover at its start point), keeping their item numbers.
fn validate_and_plan(
    vehicle: &Vehicle,
    items: &[MissionItem],
    home: GeoPoint,
    cfg: &PlannerConfig,
    in_flight: Option<&StartState>,
    first_leg: usize,
) -> PlanResult {
    crate::gcs::item_check::refuse_infinities(items)?;
    let mission = Mission::from_items_with_home(items, home, &MissionLimits::for_vehicle(vehicle))
        .map_err(|e| {
            let code = MavMissionResult::from_u8(e.mav_result())
                .unwrap_or(MavMissionResult::MAV_MISSION_ERROR);
            (code, format!("mission refused: {}", e.short()))
        })?;
    // In flight the new mission is flown from where the reference will be
    // at the take-over, straight to its first waypoint (its take-off, if
    // any, is not flown again).
    let mut mission = mission;
    if first_leg >= mission.legs.len() && first_leg > 0 {
        return Err((
            MavMissionResult::MAV_MISSION_ERROR,
            format!("mission has no leg {first_leg}"),
        ));
    }
    mission.legs.drain(..first_leg);
    let start = match in_flight {
        Some(s) => {
            mission.start = s.pos;
            *s
        }
        None => StartState::hover(mission.start, vehicle.arm.nominal),
    };
    if mission.legs.is_empty() && in_flight.is_some() {
        return Err((
            MavMissionResult::MAV_MISSION_INVALID,
            "mission refused: no leg to fly from here (in flight)".into(),
        ));
    }
    // A take-off-only mission is a hover at its start; a rest after the
    // take-off comes first when flown from the start (rest.rs).
    let plan = if mission.legs.is_empty() {
        rest::hover_plan(vehicle, &start, mission.start_hold)
    } else {
        let plan = planner::plan(vehicle, &start, &mission.legs, cfg).map_err(|e| {
            let code = match e {
                PlanError::CorridorTooNarrow { .. } => MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                _ => MavMissionResult::MAV_MISSION_INVALID,
            };
            (code, format!("mission refused: {e}"))
        })?;
        match in_flight {
            None => rest::rest_first(plan, mission.start_hold),
            Some(_) => plan,
        }
    };
    Ok(Arc::new(Planned {
        mission,
        plan,
        first_leg,
        cfg: cfg.clone(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_later_leg_is_planned_from_hover_with_the_arm_the_plan_has_there() {
        let vehicle = Vehicle::paper();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/paper_corridor.plan");
        let items = crate::mission::load_mission_file(std::path::Path::new(path)).unwrap();
        let cfg = PlannerConfig::default();
        let home = GeoPoint::DEFAULT_HOME;
        let full = validate_and_plan(&vehicle, &items, home, &cfg, None, 0).unwrap();
        // The corridor leg (to item 5): its start needs a short arm.
        let k = full.plan.legs.iter().position(|l| l.item == 5).unwrap();
        let lp = full.plan.legs[k];
        let arm = full.plan.trajectory.arm(lp.t_start);
        assert!(arm < vehicle.arm.nominal - 0.01, "arm {arm}");
        let from = StartState::hover(lp.from, arm);
        let rest = validate_and_plan(&vehicle, &items, home, &cfg, Some(&from), k).unwrap();
        assert_eq!(rest.first_leg, k);
        let items_of = |p: &Planned| p.plan.legs.iter().map(|l| l.item).collect::<Vec<_>>();
        assert_eq!(items_of(&rest)[..], items_of(&full)[k..]);
        // It starts at rest at the leg's start point.
        let s0 = replan::state_at(&rest.plan.trajectory, 0.0);
        assert!((s0.pos - lp.from).norm() < 1e-6 && s0.vel.norm() < 1e-9);
        assert!((s0.arm - arm).abs() < 1e-9);
        // Past the last leg there is nothing to plan.
        let n = full.plan.legs.len();
        assert!(validate_and_plan(&vehicle, &items, home, &cfg, Some(&from), n).is_err());
    }
}
