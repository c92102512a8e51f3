//! Mission uploads to the service.
//!
//! - `serve_upload` (issue 5 §7), the real `morphlink serve` over
//!   loopback: a generated 500-item mission, from MISSION_COUNT to the
//!   final MISSION_ACK, planning included. A second case has the same 500
//!   items with the last waypoint's altitude NaN, refused by validation
//!   before any planning: the protocol's share of the time.
//! - `replan_paper_in_flight` (issue 13, "upload → takes over"), the
//!   service core in-process ([`Core`], sans-IO) flying the paper mission
//!   against a stand-in FC that tracks the reference perfectly, in real
//!   time: the paper mission is uploaded again 1 s into its flight, and the
//!   figure is the FC time from that upload's final MISSION_ITEM to the
//!   first control step flown on the new plan. The whole path is real: the
//!   planner runs (and is timed) as the shell's worker would run it while
//!   the control loop flies on for as long, and the core picks the
//!   take-over time itself (`service::replan::margin`, from the last plan's
//!   measured first-timing time; a plan too late is made again). The
//!   per-run split is printed at the end: planning (final item →
//!   MISSION_ACK), the wait for the take-over time, and when the rest of
//!   the mission, re-timed with the full timing, was spliced in
//!   (`service::refine`).
//!
//! `cargo build --release --workspace && cargo bench --bench serve_upload`

use morphlink_test_station::rig as serve_rig;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};
use mavlink::dialects::common::{
    MavCmd, MavMessage, MavMissionResult, MavMissionType, MavModeFlag, ATTITUDE_DATA,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, NAMED_VALUE_FLOAT_DATA,
};
use morphlink::gcs::mission_protocol::{item_to_int, mission_count};
use morphlink::gcs::params::ParamProtocol;
use morphlink::link::{LinkEvent, LinkId};
use morphlink::mission::{cmd, paper_corridor, GeoPoint, MissionItem};
use morphlink::service::commander::FlightMode;
use morphlink::service::{params, Core, CoreConfig, Effect, Input, PlanRequest};
use morphlink::vehicle::Vehicle;
use morphlink_wire::text::name10;
use nalgebra::Vector3;
use serve_rig::{zigzag_mission, Bins, Gcs, Serve};

fn uploads(c: &mut Criterion) {
    let rig = Bins::find().and_then(|b| {
        let serve = Serve::start(&b, &[])?;
        let gcs = Gcs::connect(serve.gcs, 255)?;
        Ok((serve, gcs))
    });
    let (_serve, mut gcs) = match rig {
        Ok(r) => r,
        Err(e) => {
            eprintln!("serve_upload: {e}");
            std::process::exit(2);
        }
    };
    let good = zigzag_mission(500);
    let mut bad = good.clone();
    if let Some(wp) = bad
        .iter_mut()
        .rev()
        .find(|i| i.command == cmd::NAV_WAYPOINT)
    {
        wp.z = f64::NAN;
    }

    let mut g = c.benchmark_group("serve_upload");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(12));
    g.bench_function("500_items_planned_until_final_ack", |b| {
        b.iter(|| {
            let u = gcs.upload(black_box(&good), 120.0);
            match u {
                Ok(u) if u.result == MavMissionResult::MAV_MISSION_ACCEPTED => u.total,
                other => panic!("500-item upload not accepted: {other:?}"),
            }
        })
    });
    g.bench_function("500_items_refused_at_validation", |b| {
        b.iter(|| {
            let u = gcs.upload(black_box(&bad), 120.0);
            match u {
                Ok(u) if u.result != MavMissionResult::MAV_MISSION_ACCEPTED => u.total,
                other => panic!("the NaN mission was not refused: {other:?}"),
            }
        })
    });
    g.finish();
}

/// FC state period, ms (the SITL's 250 Hz).
const STEP_MS: u32 = 4;

/// The core with a stand-in FC (perfect tracking of the reference it
/// logs) and one ground station; FC time runs with the core's clock.
struct Flight {
    core: Core,
    vehicle: Vehicle,
    t_ms: u32,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    arm: f64,
    fc_armed: bool,
    /// Plan time of the last control step (its flight-log row).
    plan_t: f64,
    /// STATUSTEXT chunks to the ground stations, in order.
    texts: Vec<String>,
    /// Planning requests not yet run, and the last MISSION_ACK.
    plans: Vec<PlanRequest>,
    ack: Option<MavMissionResult>,
}

impl Flight {
    fn new() -> Flight {
        let vehicle = Vehicle::paper();
        let cfg = CoreConfig {
            vehicle: vehicle.clone(),
            system_id: 1,
            home: Some(GeoPoint::DEFAULT_HOME),
            flight_log: true,
            unix_at_start: Duration::ZERO,
        };
        let table = params::table().expect("the parameter table");
        let (core, _) = Core::new(cfg, ParamProtocol::new(table, 1, 1)).expect("a core");
        Flight {
            arm: vehicle.arm.nominal,
            core,
            vehicle,
            t_ms: 1000,
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            fc_armed: false,
            plan_t: 0.0,
            texts: Vec::new(),
            plans: Vec::new(),
            ack: None,
        }
    }

    fn input(&mut self, input: Input) -> Vec<Effect> {
        let out = self
            .core
            .handle(Duration::from_millis(self.t_ms.into()), input);
        let mut more = Vec::new();
        for e in out {
            match e {
                Effect::ToFc(MavMessage::COMMAND_LONG(c))
                    if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM =>
                {
                    self.fc_armed = c.param1 == 1.0;
                }
                Effect::Log(row) => {
                    let r = row.reference;
                    self.pos = Vector3::new(r[0], r[1], r[2]);
                    self.vel = Vector3::new(r[3], r[4], r[5]);
                    self.arm = r[9];
                    self.plan_t = row.plan_t;
                }
                Effect::ToGcs(MavMessage::STATUSTEXT(t)) => {
                    self.texts.push(t.text.to_str().unwrap_or("").to_string());
                }
                Effect::ToPeer(_, MavMessage::MISSION_ACK(a)) => self.ack = Some(a.mavtype),
                Effect::Plan(req) => self.plans.push(req),
                e => more.push(e),
            }
        }
        more
    }

    fn gcs(&mut self, msg: MavMessage) -> Vec<Effect> {
        self.input(Input::Gcs(LinkEvent::message(LinkId(0), (255, 190), msg)))
    }

    fn fc(&mut self, msg: MavMessage) {
        self.input(Input::Fc(LinkEvent::message(LinkId(1), (1, 1), msg)));
    }

    /// One FC state period: HEARTBEAT each second (offboard once armed),
    /// position, arm, ATTITUDE (the control step); a tick each 10 ms.
    fn step(&mut self) {
        self.t_ms += STEP_MS;
        let t = self.t_ms;
        if t % 1000 < STEP_MS {
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.fc_armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            // PX4 main mode OFFBOARD (6) or POSCTL (3) in bits 16–23.
            let main: u32 = if self.fc_armed { 6 } else { 3 };
            self.fc(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: main << 16,
                base_mode: base,
                ..Default::default()
            }));
            self.gcs(MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        }
        let (p, v) = (self.pos.cast::<f32>(), self.vel.cast::<f32>());
        self.fc(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t,
            x: p.x,
            y: p.y,
            z: p.z.min(0.0),
            vx: v.x,
            vy: v.y,
            vz: v.z,
        }));
        self.fc(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: t,
            value: self.arm as f32,
            name: name10("ARM_LEN"),
        }));
        self.fc(MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t,
            ..Default::default()
        }));
        if t % 10 < STEP_MS {
            self.input(Input::Tick);
        }
    }

    /// Step until `done`, at most `s` s of FC time; whether it came.
    fn run_until(&mut self, s: f64, done: impl Fn(&Flight) -> bool) -> bool {
        let end = self.t_ms + (s * 1000.0) as u32;
        while self.t_ms < end && !done(self) {
            self.step();
        }
        done(self)
    }

    fn command(&mut self, command: MavCmd, p1: f32, p7: f32) {
        self.gcs(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command,
            param1: p1,
            param7: p7,
            ..Default::default()
        }));
    }

    /// Upload `items` through the mission protocol up to the final item:
    /// the planning request it leaves pending.
    fn upload(&mut self, items: &[MissionItem]) {
        self.ack = None;
        let mission = MavMissionType::MAV_MISSION_TYPE_MISSION;
        let mut pending = self.gcs(mission_count(items.len() as u16, (1, 1), mission, 0));
        while let Some(Effect::ToPeer(_, MavMessage::MISSION_REQUEST_INT(q))) = pending.pop() {
            let item = item_to_int(&items[q.seq as usize], 1, 1).expect("an item on the wire");
            pending = self.gcs(MavMessage::MISSION_ITEM_INT(item));
        }
        assert_eq!(self.plans.len(), 1, "the final item asks for a plan");
    }

    /// Run the pending plans as the shell's worker does, the control loop
    /// flying on meanwhile for as long as each took (wall time); until
    /// no plan is asked for again.
    fn plan_in_background(&mut self) {
        self.plan_in_background_until(|_| false);
    }

    /// [`Self::plan_in_background`] until `done` (the rest left pending).
    fn plan_in_background_until(&mut self, done: impl Fn(&Flight) -> bool) {
        while !done(self) {
            let Some(req) = self.plans.pop() else {
                return;
            };
            let t0 = Instant::now();
            let done = req.run(&self.vehicle);
            let end = self.t_ms + t0.elapsed().as_millis() as u32;
            while self.t_ms < end {
                self.step();
            }
            self.input(Input::Planned(done));
        }
    }

    fn said(&self, text: &str) -> bool {
        self.texts.iter().any(|t| t.contains(text))
    }

    /// The paper mission uploaded and planned on the ground, then flown
    /// from a 1 m hover for 1 s.
    fn in_paper_mission(items: &[MissionItem]) -> Flight {
        let mut f = Flight::new();
        f.upload(items);
        f.plan_in_background();
        assert_eq!(f.ack, Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        f.run_until(0.5, |_| false);
        f.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
        f.command(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 1.0);
        assert!(f.run_until(20.0, |f| f.core.mode() == FlightMode::Hold));
        f.command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0);
        assert!(f.run_until(20.0, |f| f.core.mode() == FlightMode::Mission));
        f.run_until(1.0, |_| false);
        f
    }
}

/// One in-flight re-upload of the paper mission: FC time from its final
/// MISSION_ITEM to its MISSION_ACK, to the first step on the new plan (its
/// first timing) and to the rest of it re-timed (`None`: not improved).
fn replan_once(items: &[MissionItem]) -> (Duration, Duration, Option<Duration>) {
    let mut f = Flight::in_paper_mission(items);
    let t0 = f.t_ms;
    f.upload(items);
    // The re-timing of its rest, asked for at the take-over, runs after.
    f.plan_in_background_until(|f| f.ack.is_some());
    let acked = Duration::from_millis((f.t_ms - t0).into());
    assert_eq!(
        f.ack,
        Some(MavMissionResult::MAV_MISSION_ACCEPTED),
        "{:?}",
        f.texts
    );
    assert!(f.said("New mission takes over in"), "{:?}", f.texts);
    // Spliced: plan time counts up from < 0 to the take-over at 0 (the
    // last row's, from before the splice, does not count).
    f.plan_t = f64::NEG_INFINITY;
    assert!(
        f.run_until(30.0, |f| f.plan_t >= 0.0),
        "never took over: {:?}",
        f.texts
    );
    assert_eq!(f.core.mode(), FlightMode::Mission);
    let took_over = Duration::from_millis((f.t_ms - t0).into());
    let n = f.texts.len();
    f.plan_in_background();
    let improved = f.texts[n..]
        .iter()
        .any(|t| t.starts_with("Timing improved"))
        .then(|| Duration::from_millis((f.t_ms - t0).into()));
    (acked, took_over, improved)
}

fn replan(c: &mut Criterion) {
    let items = paper_corridor();
    let mut runs: Vec<(Duration, Duration, Option<Duration>)> = Vec::new();
    let mut g = c.benchmark_group("replan_paper_in_flight");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    g.bench_function("final_item_to_new_plan_flown", |b| {
        b.iter_custom(|n| {
            (0..n)
                .map(|_| {
                    let r = replan_once(black_box(&items));
                    runs.push(r);
                    r.1
                })
                .sum()
        })
    });
    g.finish();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let mean = |f: fn(&(Duration, Duration, Option<Duration>)) -> Duration| {
        runs.iter().map(|r| ms(f(r))).sum::<f64>() / runs.len().max(1) as f64
    };
    let improved: Vec<f64> = runs.iter().filter_map(|r| r.2.map(ms)).collect();
    eprintln!(
        "replan_paper_in_flight: {} runs, mean final item → MISSION_ACK {:.1} ms (planning), \
         → first step on the new plan {:.1} ms; rest re-timed in {} runs, mean {:.0} ms",
        runs.len(),
        mean(|r| r.0),
        mean(|r| r.1),
        improved.len(),
        improved.iter().sum::<f64>() / improved.len().max(1) as f64
    );
}

criterion_group!(serve_upload, replan, uploads);
criterion_main!(serve_upload);
