//! Unit tests of the core: inputs with synthetic time, effects and modes
//! asserted; no sockets, no sleeps. The flight controller here is a
//! stand-in that reports the reference the core flies as the vehicle's
//! state (perfect tracking) unless a test moves the vehicle itself, so
//! each test is about the core's decisions, not the controller's.

use mavlink::dialects::common::{
    MavMissionResult, MavMissionType, MavModeFlag, MavResult, ATTITUDE_DATA, COMMAND_LONG_DATA,
    HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
    NAMED_VALUE_FLOAT_DATA, PARAM_SET_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};

use super::missions::PlanStart;
use super::*;
use crate::link::LinkId;
use crate::mission::MissionItem;
use morphlink_wire::text::name10;

/// FC state period, ms (the SITL's 250 Hz).
const STEP_MS: u32 = 4;
/// The ground station's ids.
const GCS: (u8, u8) = (255, 190);

/// The core with a stand-in FC and a ground station around it.
struct Rig {
    core: Core,
    /// FC time, ms; the core's clock runs with it (real time).
    t_ms: u32,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    arm: f64,
    /// The vehicle follows the core's reference.
    tracking: bool,
    /// What the FC says in its HEARTBEAT: armed, and flying offboard.
    fc_armed: bool,
    offboard: bool,
    /// The FC's messages stop (a stall), ticks go on.
    fc_silent: bool,
    /// Ground-station HEARTBEATs at 1 Hz.
    gcs_heartbeats: bool,
    /// Everything the core said, in order.
    effects: Vec<Effect>,
}

fn event(link: u16, (sys, comp): (u8, u8), msg: MavMessage) -> LinkEvent {
    LinkEvent {
        link: LinkId(link),
        peer: PeerId {
            link: LinkId(link),
            index: 0,
        },
        header: MavHeader {
            system_id: sys.into(),
            component_id: comp,
            sequence: 0,
        },
        version: MavlinkVersion::V2,
        msg: Ok(msg),
        raw: Vec::new(),
    }
}

/// Run a planning request as the shell would, with its wall time fixed:
/// the measured planning time is the one machine-dependent input of the
/// core (it sets the take-over margin of an in-flight re-plan), so the rig
/// gives every machine the same one.
fn plan(req: PlanRequest, vehicle: &Vehicle) -> PlanDone {
    const PLAN_WALL_MS: f64 = 400.0;
    let mut done = req.run(vehicle);
    if let Ok(p) = &mut done.res {
        let p = std::sync::Arc::get_mut(p).expect("a fresh plan result is not shared");
        p.plan.stats.plan_time_ms = PLAN_WALL_MS;
    }
    done
}

impl Rig {
    fn new() -> Rig {
        let params = ParamProtocol::new(params::table().unwrap(), 1, 1);
        let cfg = CoreConfig {
            vehicle: Vehicle::paper(),
            system_id: 1,
            home: Some(GeoPoint::DEFAULT_HOME),
            flight_log: false,
            unix_at_start: Duration::ZERO,
        };
        let (core, effects) = Core::new(cfg, params).unwrap();
        let arm = core.vehicle.arm.nominal;
        Rig {
            core,
            t_ms: 1000,
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            arm,
            tracking: true,
            fc_armed: false,
            offboard: false,
            fc_silent: false,
            gcs_heartbeats: true,
            effects,
        }
    }

    fn now(&self) -> Duration {
        Duration::from_millis(self.t_ms as u64)
    }

    fn input(&mut self, input: Input) -> Vec<Effect> {
        let out = self.core.handle(self.now(), input);
        // The stand-in FC performs arming commands as PX4 does.
        for e in &out {
            if let Effect::ToFc(MavMessage::COMMAND_LONG(c)) = e {
                if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                    self.fc_armed = c.param1 == 1.0;
                    self.offboard = self.fc_armed;
                }
            }
        }
        out
    }

    fn fc(&mut self, msg: MavMessage) -> Vec<Effect> {
        self.input(Input::Fc(event(1, (1, 1), msg)))
    }

    fn gcs(&mut self, msg: MavMessage) -> Vec<Effect> {
        self.input(Input::Gcs(event(0, GCS, msg)))
    }

    /// One FC state period: position, arm, attitude (the control step),
    /// an FC HEARTBEAT each second, a tick each 10 ms. Planning requests
    /// are answered at once (the planner is run here).
    fn step(&mut self) {
        self.t_ms += STEP_MS;
        let t = self.t_ms;
        let mut out = Vec::new();
        if !self.fc_silent {
            if t % 1000 < STEP_MS {
                let hb = self.fc_heartbeat();
                out.extend(self.fc(hb));
            }
            let (p, v) = (self.pos, self.vel);
            out.extend(
                self.fc(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: t,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                })),
            );
            out.extend(
                self.fc(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms: t,
                    value: self.arm as f32,
                    name: name10("ARM_LEN"),
                })),
            );
            out.extend(self.fc(MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                ..Default::default()
            })));
        }
        if t % 10 < STEP_MS {
            if self.gcs_heartbeats && t % 1000 < STEP_MS {
                out.extend(self.gcs(gcs_heartbeat()));
            }
            out.extend(self.input(Input::Tick));
        }
        self.perform(out);
        match self.core.target {
            Some(r) if self.tracking && !self.fc_silent => {
                self.pos = r.pos;
                self.vel = r.vel;
                self.arm = r.arm;
            }
            _ => self.pos += self.vel * (STEP_MS as f64 / 1000.0),
        }
        // The ground stops a fall.
        if self.pos.z > 0.0 {
            self.pos.z = 0.0;
            self.vel = Vector3::zeros();
        }
    }

    /// Keep the effects but the planning request, which is returned (not
    /// run).
    fn keep_but_plan(&mut self, out: Vec<Effect>) -> Option<PlanRequest> {
        let mut req = None;
        for e in out {
            match e {
                Effect::Plan(q) => req = Some(q),
                e => self.effects.push(e),
            }
        }
        req
    }

    /// Keep the effects; run the plans asked for.
    fn perform(&mut self, out: Vec<Effect>) {
        for e in out {
            if let Effect::Plan(req) = e {
                let done = plan(req, &self.core.vehicle);
                let more = self.input(Input::Planned(done));
                self.perform(more);
            } else {
                self.effects.push(e);
            }
        }
    }

    fn run_for(&mut self, s: f64) {
        let end = self.t_ms + (s * 1000.0) as u32;
        while self.t_ms < end {
            self.step();
        }
    }

    /// Step until `done` (at most `s` seconds); whether it came.
    fn run_until(&mut self, s: f64, done: impl Fn(&Rig) -> bool) -> bool {
        let end = self.t_ms + (s * 1000.0) as u32;
        while self.t_ms < end {
            if done(self) {
                return true;
            }
            self.step();
        }
        done(self)
    }

    fn fc_heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.fc_armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        // PX4 main mode OFFBOARD (6) or POSCTL (3) in bits 16–23.
        let main = if self.offboard { 6 } else { 3 };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: main << 16,
            base_mode: base,
            ..Default::default()
        })
    }

    /// Send a command; the result of its COMMAND_ACK.
    fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        let out = self.gcs(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command,
            confirmation: 0,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
        }));
        let ack = out.iter().find_map(|e| match e {
            Effect::ToPeer(_, MavMessage::COMMAND_ACK(a)) if a.command == command => Some(a.result),
            _ => None,
        });
        self.perform(out);
        ack.expect("a COMMAND_ACK")
    }

    fn set_param(&mut self, name: &str, value: f32) {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        let out = self.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            ..Default::default()
        }));
        self.perform(out);
        assert_eq!(self.core.param(name), value, "{name}");
    }

    /// The STATUSTEXTs sent so far (chunks joined).
    fn texts(&self) -> Vec<String> {
        let mut texts: Vec<(u16, String)> = Vec::new();
        for e in &self.effects {
            if let Effect::ToGcs(MavMessage::STATUSTEXT(t)) = e {
                let chunk = t.text.to_str().unwrap_or("");
                match texts.last_mut() {
                    Some((id, text)) if t.id != 0 && *id == t.id => text.push_str(chunk),
                    _ => texts.push((t.id, chunk.to_string())),
                }
            }
        }
        texts.into_iter().map(|(_, t)| t).collect()
    }

    fn said(&self, text: &str) -> bool {
        self.texts().iter().any(|t| t.contains(text))
    }

    /// Messages to the FC since effect `from`.
    fn to_fc_since(&self, from: usize) -> Vec<&MavMessage> {
        self.effects[from..]
            .iter()
            .filter_map(|e| match e {
                Effect::ToFc(m) => Some(m),
                _ => None,
            })
            .collect()
    }

    /// Upload `items` by the mission protocol, planned at once; the
    /// MISSION_ACK result.
    fn upload(&mut self, items: &[MissionItem]) -> MavMissionResult {
        let req = self.upload_to_plan(items);
        let done = plan(req, &self.core.vehicle);
        let out = self.input(Input::Planned(done));
        let ack = out.iter().find_map(|e| match e {
            Effect::ToPeer(_, MavMessage::MISSION_ACK(a)) => Some(a.mavtype),
            _ => None,
        });
        self.perform(out);
        ack.expect("a MISSION_ACK")
    }

    /// Upload `items` answered with its first timing: the MISSION_ACK
    /// result and the request improving that timing (not run).
    fn upload_first(&mut self, items: &[MissionItem]) -> (MavMissionResult, PlanRequest) {
        let req = self.upload_to_plan(items);
        assert!(req.job.first, "an upload from hover is answered first");
        let done = plan(req, &self.core.vehicle);
        let mut ack = None;
        let mut improve = None;
        for e in self.input(Input::Planned(done)) {
            match e {
                Effect::ToPeer(_, MavMessage::MISSION_ACK(a)) => ack = Some(a.mavtype),
                Effect::Plan(q) => improve = Some(q),
                e => self.effects.push(e),
            }
        }
        (
            ack.expect("a MISSION_ACK"),
            improve.expect("the timing improved next"),
        )
    }

    fn mode(&self) -> FlightMode {
        self.core.mode()
    }

    /// Upload `items` up to the planning request (not run).
    fn upload_to_plan(&mut self, items: &[MissionItem]) -> PlanRequest {
        let mut pending = self.gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        }));
        for _ in 0..=items.len() {
            let mut next = Vec::new();
            for e in pending {
                match e {
                    Effect::ToPeer(_, MavMessage::MISSION_REQUEST_INT(q)) => {
                        let item = item_int(&items[q.seq as usize]);
                        next.extend(self.gcs(MavMessage::MISSION_ITEM_INT(item)));
                    }
                    Effect::Plan(req) => return req,
                    e => self.effects.push(e),
                }
            }
            pending = next;
        }
        panic!("no planning request");
    }

    /// The paper mission answered with its first timing (held), started
    /// from a 1 m hover: the rig, the improvement's request (not run) and
    /// the first plan.
    fn started_during_the_improvement() -> (Rig, PlanRequest, Arc<Planned>) {
        let mut r = Rig::new();
        let (_, improve) = r.upload_first(&crate::mission::paper_corridor());
        let first = r.core.planned.clone().unwrap();
        r.airborne(1.0);
        assert_eq!(r.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]), ACCEPTED);
        (r, improve, first)
    }

    /// The paper mission uploaded, flown from a 1 m hover to its plan.
    fn in_paper_mission() -> (Rig, Vec<MissionItem>) {
        let mut r = Rig::new();
        let items = crate::mission::paper_corridor();
        assert_eq!(r.upload(&items), MavMissionResult::MAV_MISSION_ACCEPTED);
        r.airborne(1.0);
        let res = r.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]);
        assert_eq!(res, ACCEPTED);
        assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Mission));
        (r, items)
    }

    /// Arm, take off to `alt` and settle in hold.
    fn airborne(&mut self, alt: f32) {
        self.run_for(0.5);
        assert_eq!(
            self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm(1.0)),
            ACCEPTED
        );
        let mut p = [0.0; 7];
        p[6] = alt;
        assert_eq!(self.command(MavCmd::MAV_CMD_NAV_TAKEOFF, p), ACCEPTED);
        assert!(self.run_until(10.0, |r| r.mode() == FlightMode::Hold));
        assert!((self.pos.z + alt as f64).abs() < 1e-3, "{}", self.pos.z);
    }
}

const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;

fn arm(p1: f32) -> [f32; 7] {
    [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
}

fn item_int(m: &MissionItem) -> MISSION_ITEM_INT_DATA {
    crate::gcs::mission_protocol::item_to_int(m, 1, 1).unwrap()
}

#[test]
fn arming_needs_fc_state_then_take_off_climbs_and_holds() {
    let mut r = Rig::new();
    // No FC state yet: refused, with a reason.
    let res = r.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm(1.0));
    assert_eq!(res, MavResult::MAV_RESULT_DENIED);
    assert!(
        r.said("no state from the flight controller"),
        "{:?}",
        r.texts()
    );
    // Take-off needs arming first.
    r.run_for(0.5);
    let res = r.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]);
    assert_eq!(res, MavResult::MAV_RESULT_DENIED);
    assert_eq!(r.mode(), FlightMode::Standby);
    let before = r.effects.len();
    r.airborne(1.5);
    // Arming went to the FC, then the controller's commands.
    let fc = r.to_fc_since(before);
    assert!(fc
        .iter()
        .any(|m| matches!(m, MavMessage::COMMAND_LONG(c) if c.param1 == 1.0)));
    assert!(fc
        .iter()
        .any(|m| matches!(m, MavMessage::SET_ACTUATOR_CONTROL_TARGET(c) if c.group_mlx == 0)));
    assert!(r.said("Taking off to 1.5 m") && r.said("Holding"));
    // In flight a disarm is refused, a take-off is already done.
    let res = r.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm(0.0));
    assert_eq!(res, MavResult::MAV_RESULT_DENIED);
    assert!(r.said("in flight: land first"));
    assert_eq!(r.mode(), FlightMode::Hold);
}

#[test]
fn land_descends_and_disarms_on_the_ground() {
    let mut r = Rig::new();
    r.airborne(1.0);
    assert_eq!(r.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]), ACCEPTED);
    assert_eq!(r.mode(), FlightMode::Land);
    assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Standby));
    assert!(r.said("Landed: disarmed"));
    assert!(r.pos.z.abs() < 1e-9 && !r.fc_armed);
    // On the ground, landing is refused: not flying.
    let res = r.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    assert_eq!(res, MavResult::MAV_RESULT_DENIED);
}

#[test]
fn return_to_launch_flies_home_then_lands() {
    let mut r = Rig::new();
    r.pos = Vector3::new(3.0, -2.0, 0.0);
    r.airborne(1.0);
    let res = r.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
    assert_eq!(res, ACCEPTED);
    assert_eq!(r.mode(), FlightMode::ReturnToLaunch);
    assert!(r.run_until(20.0, |r| r.mode() == FlightMode::Land));
    assert!(r.pos.xy().norm() < 1e-3, "{:?}", r.pos);
    assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Standby));
    assert!(r.said("Returning to launch") && r.said("Landed: disarmed"));
}

#[test]
fn hold_brakes_a_moving_vehicle_to_rest_within_the_tilt_limit() {
    let mut r = Rig::new();
    r.pos = Vector3::new(3.0, 0.0, 0.0);
    r.airborne(1.0);
    assert_eq!(
        r.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
        ACCEPTED
    );
    r.run_until(5.0, |r| r.vel.norm() > 0.5);
    let v0 = r.vel.norm();
    assert!(v0 > 0.3, "moving at {v0}");
    // HOLD as PX4 asks for it: DO_SET_MODE auto / loiter.
    let res = r.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(res, ACCEPTED);
    assert_eq!(r.mode(), FlightMode::Hold);
    // The reference continues the motion, then stops: no step.
    let brake = r.core.reference.clone().unwrap();
    let v = brake.traj.eval(brake.traj.start_time(), 1);
    assert!((Vector3::new(v[0], v[1], v[2]) - r.vel).norm() < 0.05);
    let a_max = r.core.brake_accel();
    let mut v_prev = r.vel;
    let mut peak: f64 = 0.0;
    for _ in 0..1250 {
        r.step();
        peak = peak.max((r.vel - v_prev).norm() / (STEP_MS as f64 / 1000.0));
        v_prev = r.vel;
    }
    assert!(
        r.vel.norm() < 1e-6 && peak <= a_max + 1e-6,
        "{peak} {a_max}"
    );
}

#[test]
fn stale_fc_state_stops_commanding_then_resumes_in_hold_from_the_real_state() {
    let mut r = Rig::new();
    r.airborne(1.0);
    assert_eq!(
        r.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
        ACCEPTED
    );
    r.run_for(0.3);
    // The FC stalls 0.5 s: the watchdog fires, nothing is commanded.
    r.fc_silent = true;
    let before = r.effects.len();
    r.run_for(0.5);
    assert!(r.said("FC state stale"), "{:?}", r.texts());
    assert!(r.to_fc_since(before).is_empty());
    assert!(r.core.reference.is_none());
    // Meanwhile the vehicle drifted (the FC's own failsafe flew it).
    r.fc_silent = false;
    r.tracking = false;
    r.pos += Vector3::new(0.2, 0.1, 0.0);
    r.vel = Vector3::new(0.3, 0.0, 0.0);
    r.step();
    r.step();
    r.tracking = true;
    assert!(r.said("FC state back after"));
    assert_eq!(r.mode(), FlightMode::Hold);
    // The hold starts where the vehicle really is.
    let t = r.core.target.unwrap();
    assert!((t.pos - r.pos).norm() < 0.01, "{:?} {:?}", t.pos, r.pos);
}

#[test]
fn gcs_loss_in_flight_acts_as_fs_gcs_act_says() {
    for (act, mode, text) in [
        (params::FS_HOLD, FlightMode::Hold, "GCS lost, holding"),
        (
            params::FS_RTL,
            FlightMode::ReturnToLaunch,
            "GCS lost, returning",
        ),
    ] {
        let mut r = Rig::new();
        r.set_param("FS_GCS_ACT", act);
        r.pos = Vector3::new(2.0, 0.0, 0.0);
        r.airborne(1.0);
        if act == params::FS_HOLD {
            // Moving when the link goes: a hold, not carrying on.
            r.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
        }
        r.gcs_heartbeats = false;
        let timeout = r.core.param("FS_GCS_TIMEOUT") as f64;
        r.run_for(timeout + 1.5);
        assert!(r.said(text), "{:?}", r.texts());
        assert_eq!(r.mode(), mode);
        // The link back is said once.
        r.gcs_heartbeats = true;
        r.run_for(1.1);
        assert!(r.said("GCS link regained"));
    }
}

#[test]
fn a_vehicle_far_off_its_reference_lands_where_it_is() {
    let mut r = Rig::new();
    r.airborne(1.5);
    r.tracking = false;
    r.pos += Vector3::new(3.0, 0.0, 0.0);
    assert!(r.run_until(1.0, |r| r.mode() == FlightMode::Land));
    assert!(r.said("tracking error"), "{:?}", r.texts());
    assert_eq!(r.mode(), FlightMode::Land);
    // Down from where the estimate has it, not back to the hover point
    // 3 m away.
    r.step();
    let t = r.core.target.unwrap();
    let off = (t.pos.xy() - r.pos.xy()).norm();
    assert!(off < 1.0, "{off}");
}

#[test]
fn offboard_lost_leaves_the_fc_the_landing_and_disarm_on_the_ground_works() {
    let mut r = Rig::new();
    r.airborne(1.0);
    r.offboard = false;
    r.run_for(1.1);
    assert!(r.said("offboard lost, the FC is landing"));
    assert_eq!(r.mode(), FlightMode::Land);
    assert!(r.core.reference.is_none() && r.core.fs.fc_led);
    // The FC lands it; on the ground a disarm always works (forced).
    r.tracking = false;
    r.pos.z = 0.0;
    r.run_for(0.1);
    let before = r.effects.len();
    let res = r.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm(0.0));
    assert_eq!(res, ACCEPTED);
    let fc = r.to_fc_since(before);
    assert!(matches!(fc.last(), Some(MavMessage::COMMAND_LONG(c)) if c.param2 == FORCE_DISARM));
    assert_eq!(r.mode(), FlightMode::Standby);
}

#[test]
fn a_ground_impact_is_reported_and_stops_the_motors() {
    let mut r = Rig::new();
    r.airborne(1.0);
    r.tracking = false;
    r.vel = Vector3::new(0.0, 0.0, 4.0);
    assert!(r.run_until(1.0, |r| r.mode() == FlightMode::Standby));
    assert!(r.said("Crash: ground impact at 4.0 m/s"), "{:?}", r.texts());
    assert!(!r.fc_armed);
}

#[test]
fn the_paper_mission_flies_to_its_start_then_its_legs_and_lands() {
    let mut r = Rig::new();
    let items = crate::mission::paper_corridor();
    assert_eq!(r.upload(&items), MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(r.said("legs "), "{:?}", r.texts());
    r.airborne(1.0);
    let res = r.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]);
    assert_eq!(res, ACCEPTED);
    assert!(r.said("Mission: to the start point"));
    assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Mission));
    assert!(r.said("Mission started"));
    // Every leg reached, in order, then the mission's landing.
    assert!(r.run_until(40.0, |r| r.mode() != FlightMode::Mission));
    let reached: Vec<u16> = r
        .effects
        .iter()
        .filter_map(|e| match e {
            Effect::ToGcs(MavMessage::MISSION_ITEM_REACHED(m)) => Some(m.seq),
            _ => None,
        })
        .collect();
    let planned = r.core.active.clone().unwrap();
    let legs: Vec<u16> = planned.plan.legs.iter().map(|l| l.item).collect();
    assert_eq!(reached, legs);
    assert!(r.said("Mission complete"));
    assert!(r.run_until(20.0, |r| r.mode() == FlightMode::Standby));
}

#[test]
fn an_upload_in_flight_takes_over_from_the_reference_and_a_late_plan_is_made_again() {
    let (mut r, items) = Rig::in_paper_mission();
    r.run_for(1.0);
    // A plan result that comes after its take-over time is too late: the
    // core plans again for the flight as it is then.
    let req = r.upload_to_plan(&items);
    let PlanStart::InFlight { at, .. } = req.job.start.clone() else {
        panic!("in mission an upload is planned from the reference");
    };
    assert!(r.core.replan_pending);
    let done = plan(req, &r.core.vehicle);
    // Let the take-over time pass, then deliver the result.
    while r.core.ref_time(r.core.reference.as_ref().unwrap()) < at + 0.01 {
        r.step();
    }
    let out = r.input(Input::Planned(done));
    let again = out.iter().find_map(|e| match e {
        Effect::Plan(q) => Some(q.job.attempt),
        _ => None,
    });
    assert_eq!(again, Some(1), "planned again");
    // Delivered in time, it takes over without a step in the reference.
    let before = r.core.target.unwrap();
    r.perform(out);
    assert!(r.said("New mission takes over in"), "{:?}", r.texts());
    assert!(!r.core.replan_pending);
    r.step();
    let after = r.core.target.unwrap();
    assert!((after.pos - before.pos).norm() < 0.05);
    assert_eq!(r.mode(), FlightMode::Mission);
}

#[test]
fn the_governor_holds_the_plan_before_a_corridor_then_gives_up_to_hold() {
    let (mut r, _) = Rig::in_paper_mission();
    let plan = r.core.active.clone().unwrap();
    let entrance = plan
        .plan
        .legs
        .iter()
        .find(|l| l.corridor.is_some())
        .unwrap()
        .t_start;
    let tau = |r: &Rig| r.core.ref_time(r.core.reference.as_ref().unwrap());
    assert!(r.run_until(20.0, |r| tau(r) >= entrance - 0.3));
    // The vehicle stops where it is (a burst held it back): the plan's
    // clock is held short of the entrance, the mission waits for it.
    r.tracking = false;
    r.vel = Vector3::zeros();
    r.run_for(2.0);
    assert_eq!(r.mode(), FlightMode::Mission);
    let g = r.core.pilot.governor().unwrap();
    assert!(g.holding() && g.delay() > 1.5, "{}", g.delay());
    assert!(tau(&r) < entrance, "{} {entrance}", tau(&r));
    // Not for ever: after GOV_HOLD_MAX it gives up to HOLD, braking from
    // where the vehicle is.
    let max = r.core.param("GOV_HOLD_MAX") as f64;
    assert!(r.run_until(max, |r| r.mode() == FlightMode::Hold));
    assert!(r.said("Governor: off the plan"), "{:?}", r.texts());
    r.step();
    let t = r.core.target.unwrap();
    assert!((t.pos - r.pos).norm() < 0.05);
}

#[test]
fn an_upload_during_a_governor_hold_takes_over_at_a_time_of_the_held_clock() {
    let (mut r, items) = Rig::in_paper_mission();
    let legs = &r.core.active.as_ref().unwrap().plan.legs;
    let entrance = legs.iter().find(|l| l.corridor.is_some()).unwrap().t_start;
    let tau = |r: &Rig| r.core.ref_time(r.core.reference.as_ref().unwrap());
    assert!(r.run_until(20.0, |r| tau(r) >= entrance - 0.4));
    r.tracking = false;
    r.vel = Vector3::zeros();
    r.run_for(1.0);
    assert!(r.core.pilot.governor().unwrap().holding());
    // The upload is planned from the reference a margin ahead of the held
    // clock, not of FC time.
    let req = r.upload_to_plan(&items);
    let PlanStart::InFlight { at, .. } = req.job.start.clone() else {
        panic!("planned from the reference");
    };
    let (tau0, fc0) = (tau(&r), r.core.fc_time());
    assert!(at > tau0 && at < tau0 + 10.0, "{at} {tau0}");
    // Longer than the margin passes in FC time while the clock is held:
    // the plan still fits (its take-over time has not come) and takes over.
    let done = plan(req, &r.core.vehicle);
    while r.core.fc_time() < fc0 + (at - tau0) + 0.5 {
        r.step();
    }
    assert!(tau(&r) < at, "the held clock has not reached the take-over");
    let out = r.input(Input::Planned(done));
    // Not planned again (only its rest re-timed, from a later leg).
    assert!(!out.iter().any(|e| matches!(
        e,
        Effect::Plan(q) if !matches!(q.job.start, PlanStart::Refine { .. })
    )));
    r.perform(out);
    assert!(r.said("New mission takes over in"), "{:?}", r.texts());
    assert_eq!(r.mode(), FlightMode::Mission);
}

/// The MISSION_ITEM_REACHED sequence numbers sent so far.
fn reached(r: &Rig) -> Vec<u16> {
    r.effects
        .iter()
        .filter_map(|e| match e {
            Effect::ToGcs(MavMessage::MISSION_ITEM_REACHED(m)) => Some(m.seq),
            _ => None,
        })
        .collect()
}

#[test]
fn an_upload_in_flight_takes_over_with_its_first_timing_then_its_rest_is_re_timed() {
    let (mut r, items) = Rig::in_paper_mission();
    r.run_for(1.0);
    let tau = |r: &Rig| r.core.ref_time(r.core.reference.as_ref().unwrap());
    let before = reached(&r);
    let n = r.texts().len();
    let said = |r: &Rig, text: &str| r.texts()[n..].iter().any(|t| t.contains(text));
    // Answered with the first timing, taking over the margin its expected
    // planning time needs (the rig's plans all take 400 ms), not the old
    // 1.5 × 0.4 + 0.3 s.
    let req = r.upload_to_plan(&items);
    assert!(req.job.first);
    let PlanStart::InFlight { at, .. } = req.job.start.clone() else {
        panic!("planned from the reference");
    };
    let lead = at - tau(&r);
    assert!(
        (lead - replan::margin(0.4, r.core.fc_rate, 0)).abs() < 0.02,
        "{lead}"
    );
    assert!(lead < 0.65, "{lead}");
    let done = plan(req, &r.core.vehicle);
    let first = done.res.as_ref().unwrap().clone();
    let out = r.input(Input::Planned(done));
    let ack = out.iter().find_map(|e| match e {
        Effect::ToPeer(_, MavMessage::MISSION_ACK(a)) => Some(a.mavtype),
        _ => None,
    });
    assert_eq!(ack, Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    let refine = r.keep_but_plan(out);
    assert!(said(&r, "New mission takes over in"), "{:?}", r.texts());
    assert!(said(&r, "; improving its timing"), "{:?}", r.texts());
    // The rest is re-timed from a whole leg far enough ahead.
    let q = refine.expect("the rest re-timed");
    let PlanStart::Refine { leg, at: at2, .. } = q.job.start.clone() else {
        panic!("a re-timing: {:?}", q.job.start);
    };
    assert!(leg >= 1);
    assert_eq!(at2, first.plan.legs[leg].t_start);
    assert!(at2 - tau(&r) >= replan::refine_lead(r.core.plan_wall_s, r.core.fc_rate) - 1e-9);
    let done = plan(q, &r.core.vehicle);
    let rest = done.res.as_ref().unwrap().clone();
    assert_eq!(rest.first_leg, leg);
    let target = r.core.target.unwrap();
    let out = r.input(Input::Planned(done));
    r.perform(out);
    assert!(said(&r, "Timing improved"), "{:?}", r.texts());
    r.step();
    assert!((r.core.target.unwrap().pos - target.pos).norm() < 0.05);
    // Shorter than the first timing, the same legs in order, each reached
    // once, the mission flown to its end.
    let flown = r.core.active.clone().unwrap();
    let end = |p: &Planned| p.plan.legs.last().unwrap().t_end;
    assert!(
        end(&flown) + at2 < end(&first) - 0.1,
        "{} {}",
        end(&flown) + at2,
        end(&first)
    );
    let items_of = |p: &Planned| p.plan.legs.iter().map(|l| l.item).collect::<Vec<_>>();
    assert_eq!(items_of(&flown), items_of(&first));
    assert!(r.run_until(60.0, |r| r.mode() != FlightMode::Mission));
    let after = &reached(&r)[before.len()..];
    assert_eq!(after, &items_of(&first)[..], "{:?}", r.texts());
    assert!(r.said("Mission complete"));
}

#[test]
fn an_upload_the_planner_refuses_from_one_take_over_is_tried_from_a_later_one() {
    let (mut r, items) = Rig::in_paper_mission();
    r.run_for(1.0);
    let refused = |req: PlanRequest, planner_refused| PlanDone {
        job: req.job,
        res: Err((
            MavMissionResult::MAV_MISSION_INVALID,
            "mission refused: no trajectory keeps the arm length limit".into(),
        )),
        planner_refused,
    };
    let mut req = r.upload_to_plan(&items);
    let mut last_at = f64::NEG_INFINITY;
    // The planner's refusal from a take-over state: tried again from a
    // later one, the upload not answered meanwhile.
    for attempt in 1..replan::MAX_ATTEMPTS {
        let PlanStart::InFlight { at, .. } = req.job.start.clone() else {
            panic!("planned from the reference");
        };
        assert!(at > last_at);
        last_at = at;
        let out = r.input(Input::Planned(refused(req, true)));
        assert!(!out
            .iter()
            .any(|e| matches!(e, Effect::ToPeer(_, MavMessage::MISSION_ACK(_)))));
        req = r.keep_but_plan(out).expect("planned again");
        assert_eq!(req.job.attempt, attempt);
    }
    // Refused from every one: the refusal is the answer, the flight goes on.
    let out = r.input(Input::Planned(refused(req, true)));
    let ack = out.iter().find_map(|e| match e {
        Effect::ToPeer(_, MavMessage::MISSION_ACK(a)) => Some(a.mavtype),
        _ => None,
    });
    assert_eq!(ack, Some(MavMissionResult::MAV_MISSION_INVALID));
    assert!(r.keep_but_plan(out).is_none());
    assert_eq!(r.mode(), FlightMode::Mission);
    // A refusal of the mission itself is answered at once.
    let req = r.upload_to_plan(&items);
    let out = r.input(Input::Planned(refused(req, false)));
    assert!(out
        .iter()
        .any(|e| matches!(e, Effect::ToPeer(_, MavMessage::MISSION_ACK(_)))));
    assert!(r.keep_but_plan(out).is_none());
}

#[test]
fn a_re_timing_too_late_for_its_leg_leaves_the_first_timing_flying() {
    let (mut r, items) = Rig::in_paper_mission();
    r.run_for(1.0);
    let tau = |r: &Rig| r.core.ref_time(r.core.reference.as_ref().unwrap());
    let n = r.texts().len();
    let req = r.upload_to_plan(&items);
    let done = plan(req, &r.core.vehicle);
    let out = r.input(Input::Planned(done));
    let mut q = r.keep_but_plan(out).expect("the rest re-timed");
    let first = r.core.active.clone().unwrap();
    // Every re-timing delivered after its leg's start: each is tried again
    // from a later leg while one is far enough ahead, the first plan flown
    // meanwhile, until none is left or the attempts run out.
    let mut tries = 0;
    loop {
        let PlanStart::Refine { at, leg, .. } = q.job.start.clone() else {
            panic!("a re-timing");
        };
        assert_eq!(q.job.attempt, tries);
        tries += 1;
        let done = plan(q, &r.core.vehicle);
        while tau(&r) < at + 0.01 {
            r.step();
        }
        let out = r.input(Input::Planned(done));
        assert!(Arc::ptr_eq(r.core.active.as_ref().unwrap(), &first));
        match r.keep_but_plan(out) {
            Some(next) => {
                let PlanStart::Refine { leg: later, .. } = next.job.start else {
                    panic!("a re-timing");
                };
                assert!(later > leg);
                q = next;
            }
            None => break,
        }
    }
    assert!((2..=replan::MAX_ATTEMPTS).contains(&tries), "{tries}");
    assert!(!r.texts()[n..].iter().any(|t| t.contains("Timing improved")));
    assert!(r.said("Timing not improved in time"), "{:?}", r.texts());
    assert_eq!(r.mode(), FlightMode::Mission);
    assert!(r.run_until(60.0, |r| r.mode() != FlightMode::Mission));
    assert!(r.said("Mission complete"));
}

#[test]
fn a_new_upload_in_flight_stops_the_re_timing_of_the_one_it_replaces() {
    let (mut r, items) = Rig::in_paper_mission();
    r.run_for(1.0);
    let req = r.upload_to_plan(&items);
    let done = plan(req, &r.core.vehicle);
    let out = r.input(Input::Planned(done));
    let q = r.keep_but_plan(out).expect("the rest re-timed");
    let PlanStart::Refine { cancel, .. } = q.job.start.clone() else {
        panic!("a re-timing");
    };
    r.run_for(0.3);
    let n = r.texts().len();
    assert!(!cancel.load(std::sync::atomic::Ordering::Relaxed));
    // A second upload takes over before the re-timing is in: that
    // re-timing is stopped, and its late result changes nothing.
    let req = r.upload_to_plan(&items);
    let done2 = plan(req, &r.core.vehicle);
    let out = r.input(Input::Planned(done2));
    assert!(cancel.load(std::sync::atomic::Ordering::Relaxed));
    r.keep_but_plan(out);
    let second = r.core.active.clone().unwrap();
    let stale = plan(q, &r.core.vehicle);
    let out = r.input(Input::Planned(stale));
    r.perform(out);
    assert!(Arc::ptr_eq(r.core.active.as_ref().unwrap(), &second));
    assert!(!r.texts()[n..].iter().any(|t| t.contains("Timing improved")));
}

#[test]
fn a_stall_while_landing_resumes_the_landing_from_the_real_state() {
    let mut r = Rig::new();
    r.airborne(2.0);
    assert_eq!(r.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]), ACCEPTED);
    r.run_for(1.0);
    r.fc_silent = true;
    r.run_for(0.5);
    r.fc_silent = false;
    r.run_for(0.1);
    assert!(r.said("FC state back after"), "{:?}", r.texts());
    assert!(r.said(": landing"));
    assert_eq!(r.mode(), FlightMode::Land);
    assert!(r.run_until(15.0, |r| r.mode() == FlightMode::Standby));
    assert!(r.said("Landed: disarmed"));
}

#[test]
fn the_fc_disarming_itself_in_flight_ends_the_flight_and_is_said() {
    let mut r = Rig::new();
    r.airborne(1.0);
    r.fc_armed = false;
    r.offboard = false;
    r.run_for(1.1);
    assert_eq!(r.mode(), FlightMode::Standby);
    assert!(r.core.reference.is_none());
    assert!(r.said("Flight controller disarmed"), "{:?}", r.texts());
}

#[test]
fn the_mission_cannot_jump_inside_the_trajectory_being_flown() {
    let (mut r, _) = Rig::in_paper_mission();
    let res = r.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, arm(3.0));
    assert_eq!(res, MavResult::MAV_RESULT_DENIED);
    assert!(r.said("cannot jump inside the trajectory being flown"));
    assert_eq!(r.mode(), FlightMode::Mission);
}

#[test]
fn arming_asks_the_fc_for_positions_at_the_control_rate() {
    let mut r = Rig::new();
    let before = r.effects.len();
    r.airborne(1.0);
    // MPC_ATT_HZ 250: LOCAL_POSITION_NED (id 32) every 4000 µs.
    let asked: Vec<_> = r
        .to_fc_since(before)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                Some((c.param1, c.param2))
            }
            _ => None,
        })
        .collect();
    assert_eq!(asked, vec![(32.0, 4000.0)]);
}

#[test]
fn a_repeated_fc_state_gets_the_same_setpoints_and_moves_no_state_on() {
    // Two like flights mid-mission (estimator, governor and both loops
    // running); in one the FC sends the state of the last step again, as
    // a lockstep SITL does when the answer is late.
    let (mut a, _) = Rig::in_paper_mission();
    let (mut b, _) = Rig::in_paper_mission();
    a.run_for(2.0);
    b.run_for(2.0);
    let last = a.core.fc.setpoints.clone();
    assert_eq!(last.0, a.t_ms);
    assert_eq!(last.1.len(), 2, "motors and servo: {:?}", last.1);
    let again: Vec<MavMessage> = a
        .fc(MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: a.t_ms,
            ..Default::default()
        }))
        .into_iter()
        .filter_map(|e| match e {
            Effect::ToFc(m) => Some(m),
            _ => None,
        })
        .collect();
    assert_eq!(again, last.1);
    // The next step is the one the other flight takes: nothing moved on.
    let (fa, fb) = (a.effects.len(), b.effects.len());
    a.step();
    b.step();
    assert_eq!(a.to_fc_since(fa), b.to_fc_since(fb));
    assert_eq!(a.core.pilot.estimate(), b.core.pilot.estimate());
}

/// The plan the full automatic timing gives `items` straight away (what
/// the service answered with before it answered with the first timing).
fn full_timing(r: &Rig, items: &[MissionItem]) -> Arc<Planned> {
    let job = PlanJob {
        items: items.to_vec(),
        start: PlanStart::Hover,
        attempt: 0,
        first: false,
    };
    let req = PlanRequest {
        job,
        home: GeoPoint::DEFAULT_HOME,
        cfg: PlannerConfig::default(),
    };
    plan(req, &r.core.vehicle).res.unwrap()
}

/// The same flown duration, to within what the upload's 0.1 mm rounding of
/// local positions (MISSION_ITEM_INT) moves it.
fn same_duration(a: &Planned, b: &Planned) -> bool {
    (a.plan.duration() - b.plan.duration()).abs() < 1e-4
}

#[test]
fn an_upload_is_answered_with_its_first_timing_then_holds_the_full_one() {
    let mut r = Rig::new();
    let items = crate::mission::paper_corridor();
    let (ack, improve) = r.upload_first(&items);
    assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(r.said("; improving its timing"), "{:?}", r.texts());
    let first = r.core.planned.clone().unwrap();
    let PlanStart::Improve { of, .. } = &improve.job.start else {
        panic!("not an improvement: {:?}", improve.job.start);
    };
    assert!(Arc::ptr_eq(of, &first));
    // The improvement is the full timing of the same legs: it replaces
    // the held plan and is said.
    let out = r.input(Input::Planned(plan(improve, &r.core.vehicle)));
    r.perform(out);
    let held = r.core.planned.clone().unwrap();
    let full = full_timing(&r, &items);
    assert!(same_duration(&held, &full), "{} s", held.plan.duration());
    assert!(
        held.plan.duration() < first.plan.duration() - 1.0,
        "{} s against the first {} s",
        held.plan.duration(),
        first.plan.duration()
    );
    let said = format!("Timing improved: legs 5, {:.1} s", full.plan.duration());
    assert!(r.said(&said), "{:?}", r.texts());
    assert!(r.core.improving.is_none());
}

#[test]
fn a_mission_start_during_the_improvement_waits_at_the_start_point_for_it() {
    let mut r = Rig::new();
    let items = crate::mission::paper_corridor();
    let (_, improve) = r.upload_first(&items);
    r.airborne(1.0);
    assert_eq!(r.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]), ACCEPTED);
    // The mission does not start without it: the vehicle holds the start
    // point (up to IMPROVE_WAIT_MAX: the next test).
    assert!(!r.run_until(15.0, |r| r.mode() == FlightMode::Mission));
    assert!(
        r.said("Mission: at the start point, waiting for its improved timing"),
        "{:?}",
        r.texts()
    );
    let start = r
        .core
        .planned
        .as_ref()
        .unwrap()
        .plan
        .trajectory
        .position(0.0);
    assert!(
        (r.pos - start).norm() < 0.1,
        "{:?} against {start:?}",
        r.pos
    );
    let out = r.input(Input::Planned(plan(improve, &r.core.vehicle)));
    r.perform(out);
    assert!(r.run_until(1.0, |r| r.mode() == FlightMode::Mission));
    let flown = r.core.active.clone().unwrap();
    assert!(Arc::ptr_eq(&flown, r.core.planned.as_ref().unwrap()));
    let full = full_timing(&r, &items);
    assert!(same_duration(&flown, &full), "{} s", flown.plan.duration());
}

#[test]
fn a_failed_improvement_flies_the_first_timing_and_says_so() {
    let (mut r, improve, first) = Rig::started_during_the_improvement();
    r.run_for(3.0);
    let failed = PlanDone {
        job: improve.job,
        res: Err((
            MavMissionResult::MAV_MISSION_ERROR,
            "no timing kept every limit".into(),
        )),
        planner_refused: true,
    };
    let out = r.input(Input::Planned(failed));
    r.perform(out);
    let said = format!(
        "Timing not improved, {:.1} s kept: no timing kept every limit",
        first.plan.duration()
    );
    assert!(r.said(&said), "{:?}", r.texts());
    assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Mission));
    assert!(Arc::ptr_eq(r.core.active.as_ref().unwrap(), &first));
    assert!(Arc::ptr_eq(r.core.planned.as_ref().unwrap(), &first));
}

#[test]
fn an_improvement_of_a_replaced_upload_is_dropped() {
    let mut r = Rig::new();
    let items = crate::mission::paper_corridor();
    let (_, stale) = r.upload_first(&items);
    // A new upload meanwhile: answered, improved and held.
    assert_eq!(r.upload(&items), MavMissionResult::MAV_MISSION_ACCEPTED);
    let held = r.core.planned.clone().unwrap();
    let improved = |r: &Rig| {
        r.texts()
            .iter()
            .filter(|t| t.starts_with("Timing improved"))
            .count()
    };
    assert_eq!(improved(&r), 1);
    // The stale improvement was told to stop: it ends at its first trial.
    let PlanStart::Improve { cancel, .. } = &stale.job.start else {
        panic!("not an improvement");
    };
    assert!(cancel.load(std::sync::atomic::Ordering::Relaxed));
    let done = plan(stale, &r.core.vehicle);
    let Err((_, why)) = &done.res else {
        panic!("a stopped improvement planned: {:?}", done.res.map(|_| ()));
    };
    assert_eq!(why, "mission refused: planning cancelled");
    let out = r.input(Input::Planned(done));
    r.perform(out);
    assert!(Arc::ptr_eq(r.core.planned.as_ref().unwrap(), &held));
    assert_eq!(improved(&r), 1, "{:?}", r.texts());
}

#[test]
fn a_start_waits_for_the_improvement_only_so_long_then_flies_the_first_timing() {
    let (mut r, improve, first) = Rig::started_during_the_improvement();
    let wait = super::improve::IMPROVE_WAIT_MAX.as_secs_f64();
    assert!(!r.run_until(wait - 1.0, |r| r.mode() == FlightMode::Mission));
    assert!(r.run_until(15.0, |r| r.mode() == FlightMode::Mission));
    let said = format!(
        "Mission: no improved timing after {wait} s, flying the first ({:.1} s)",
        first.plan.duration()
    );
    assert!(r.said(&said), "{:?}", r.texts());
    assert!(Arc::ptr_eq(r.core.active.as_ref().unwrap(), &first));
    // Still held when it comes: the next start flies it.
    let out = r.input(Input::Planned(plan(improve, &r.core.vehicle)));
    r.perform(out);
    assert!(r.said("Timing improved: legs 5, "), "{:?}", r.texts());
    assert!(Arc::ptr_eq(r.core.active.as_ref().unwrap(), &first));
    let held = r.core.planned.clone().unwrap();
    assert!(held.plan.duration() < first.plan.duration() - 1.0);
}

#[test]
fn an_improvement_a_start_waits_for_is_not_stopped_by_a_new_upload() {
    let (mut r, improve, _) = Rig::started_during_the_improvement();
    r.run_for(3.0);
    assert_eq!(
        r.upload(&crate::mission::paper_corridor()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let PlanStart::Improve { of, cancel } = &improve.job.start else {
        panic!("not an improvement");
    };
    assert!(!cancel.load(std::sync::atomic::Ordering::Relaxed));
    let of = of.clone();
    // The start flies what it waited for: the old plan, improved.
    let out = r.input(Input::Planned(plan(improve, &r.core.vehicle)));
    r.perform(out);
    assert!(r.run_until(10.0, |r| r.mode() == FlightMode::Mission));
    let flown = r.core.active.clone().unwrap();
    assert!(!Arc::ptr_eq(&flown, r.core.planned.as_ref().unwrap()));
    assert!(flown.plan.duration() < of.plan.duration() - 1.0);
}
