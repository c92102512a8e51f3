//! Hostile input against `morphlink serve` (in-process, `service::run_until`)
//! and the lockstep SITL, as a table: every row is an input a hostile or
//! broken ground station sends, with the exact answer and STATUSTEXT it
//! must get. After every row the mission uploaded at the start must still
//! be there, unchanged, and no frame from a ground station may have
//! reached the flight controller unless the row says so (a relay between
//! the service and the SITL records what the FC is sent).
//!
//! Waits are event-driven: each row ends with a sentinel request (a
//! PARAM_REQUEST_READ) that the service answers in order, so an answer the
//! row should not get would have arrived before the sentinel's.

// SET_MODE and REQUEST_DATA_STREAM are deprecated, and still sent.
#![allow(deprecated)]

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, Message};
use morphlink::gcs::command::command_long;
use morphlink::gcs::mission_protocol::item_from_int;
use morphlink::link::frame::{crc_extra, encode_v2, encode_v2_raw, parse_datagram};
use morphlink::link::{Endpoint, Parsed};
use morphlink::mission::{GeoPoint, MissionItem};
use morphlink::service::{self, ServeConfig};
use morphlink_test_station::Station;
use morphlink_wire::payload::CommandAckView;

const GCS_SYS: u8 = 255;
/// Another ground station, for the GCS_SYSID_* rows.
const OTHER_SYS: u8 = 254;
const WAIT: f64 = 10.0;

// ---- the rig: service + relay + lockstep SITL ---------------------------

/// Frames the service sent towards the FC: (system id, component id,
/// sequence, message id).
type Seen = Arc<Mutex<Vec<(u8, u8, u8, u32)>>>;

struct Rig {
    rt: tokio::runtime::Runtime,
    stop_serve: Option<tokio::sync::oneshot::Sender<()>>,
    serve: Option<tokio::task::JoinHandle<Result<(), service::ServeError>>>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    to_fc: Seen,
    gcs_addr: SocketAddr,
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("morphlink-hostile-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn serve_config(dir: &std::path::Path, signing_key: Option<PathBuf>) -> ServeConfig {
    let lo = Endpoint::UdpIn {
        host: "127.0.0.1".into(),
        port: 0,
    };
    ServeConfig {
        gcs: vec![lo.clone()],
        fc: lo,
        vehicle: morphlink::vehicle::Vehicle::load(None).unwrap(),
        params_file: Some(dir.join("params.toml")),
        tlog: Some(dir.join("serve.tlog")),
        signing_key,
        fc_signing_key: None,
        system_id: 1,
        home: Some(GeoPoint::DEFAULT_HOME),
        flight_log: None,
        signing_state: None,
    }
}

impl Rig {
    /// Start the service; with `sitl`, the lockstep SITL behind a relay.
    fn start(cfg: ServeConfig, sitl: bool) -> Rig {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (bound_tx, bound_rx) = std::sync::mpsc::channel();
        let serve = rt.spawn(service::run_until(
            cfg,
            async move {
                let _ = stop_rx.await;
            },
            move |b| {
                let _ = bound_tx.send(b.clone());
            },
        ));
        let bound = bound_rx
            .recv_timeout(Duration::from_secs(30))
            .expect("serve starts");
        let gcs_addr = bound.gcs[0].unwrap();
        let fc_addr = bound.fc.unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let to_fc: Seen = Arc::default();
        let mut threads = Vec::new();
        if sitl {
            let (relay_addr, t) = relay(fc_addr, stop.clone(), to_fc.clone());
            threads.extend(t);
            let mut opts = morphlink_sim::sitl::SitlOptions::new(
                format!("udpout:{relay_addr}").parse().unwrap(),
                morphlink::vehicle::Vehicle::load(None).unwrap(),
            );
            opts.lockstep = true;
            let sitl = morphlink_sim::sitl::Sitl::new(opts).unwrap();
            let s = stop.clone();
            threads.push(std::thread::spawn(move || {
                let _ = sitl.run(&s);
            }));
        }
        Rig {
            rt,
            stop_serve: Some(stop_tx),
            serve: Some(serve),
            stop,
            threads,
            to_fc,
            gcs_addr,
        }
    }

    /// Frames from anyone but the service itself (system 1) the FC got.
    fn foreign_at_fc(&self) -> Vec<(u8, u8, u8, u32)> {
        self.to_fc
            .lock()
            .unwrap()
            .iter()
            .filter(|(s, ..)| *s != 1)
            .copied()
            .collect()
    }

    /// Send a read the service passes on to the FC and wait until the
    /// relay has it: everything the service forwarded before it is then
    /// recorded (one task, one socket, in order).
    fn barrier(&self, g: &mut Gcs) {
        let h = g.header();
        let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: 0,
            target_system: 1,
            target_component: 2,
            param_id: "".into(),
        });
        g.send_raw(&encode_v2(h, &read));
        let deadline = Instant::now() + Duration::from_secs_f64(WAIT);
        let mark = (g.st.system_id, h.component_id, h.sequence, 20);
        while !self.foreign_at_fc().contains(&mark) {
            assert!(
                Instant::now() < deadline,
                "the barrier never reached the FC"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Stop cleanly (the service saves its state).
    fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(tx) = self.stop_serve.take() {
            let _ = tx.send(());
        }
        if let Some(s) = self.serve.take() {
            self.rt.block_on(s).unwrap().unwrap();
        }
    }
}

/// A UDP relay: the SITL sends to the returned address, the relay passes
/// each datagram to the service's FC port and the service's datagrams
/// back to the SITL, recording who each frame towards the FC is from.
fn relay(
    fc: SocketAddr,
    stop: Arc<AtomicBool>,
    seen: Seen,
) -> (SocketAddr, Vec<std::thread::JoinHandle<()>>) {
    let sitl_side = UdpSocket::bind("127.0.0.1:0").unwrap();
    let serve_side = UdpSocket::bind("127.0.0.1:0").unwrap();
    serve_side.connect(fc).unwrap();
    for s in [&sitl_side, &serve_side] {
        s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    }
    let addr = sitl_side.local_addr().unwrap();
    let sitl_peer: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
    let (a, b) = (
        sitl_side.try_clone().unwrap(),
        serve_side.try_clone().unwrap(),
    );
    let (st, peer) = (stop.clone(), sitl_peer.clone());
    let up = std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while !st.load(Ordering::Relaxed) {
            if let Ok((n, from)) = a.recv_from(&mut buf) {
                *peer.lock().unwrap() = Some(from);
                let _ = b.send(&buf[..n]);
            }
        }
    });
    let down = std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(n) = serve_side.recv(&mut buf) {
                for p in parse_datagram(&buf[..n]) {
                    if let Parsed::Frame(f) = p {
                        let h = f.header;
                        seen.lock().unwrap().push((
                            h.system_id as u8,
                            h.component_id,
                            h.sequence,
                            f.msg_id,
                        ));
                    }
                }
                if let Some(to) = *sitl_peer.lock().unwrap() {
                    let _ = sitl_side.send_to(&buf[..n], to);
                }
            }
        }
    });
    (addr, vec![up, down])
}

// ---- the ground station ----------------------------------------------------

/// What came back, in order (telemetry left out).
#[derive(Debug, Clone, PartialEq)]
enum Reply {
    CommandAck(u16, u8),
    MissionAck(u8),
    ParamValue(String, f32),
    ParamError(String),
    MissionRequest(u16),
    Text(String),
}

/// The shared test ground station, with the reply queue these rows read.
struct Gcs {
    st: Station,
    queue: VecDeque<Reply>,
    heartbeats: u32,
    partial: Option<(u16, String)>,
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).trim_end().to_string()
}

impl Gcs {
    fn new(to: SocketAddr) -> Gcs {
        let mut st = Station::connect(to, Duration::from_millis(100)).unwrap();
        st.system_id = GCS_SYS;
        Gcs {
            st,
            queue: VecDeque::new(),
            heartbeats: 0,
            partial: None,
        }
    }

    fn header(&mut self) -> MavHeader {
        self.st.header()
    }

    fn frame(&mut self, msg: &MavMessage) -> Vec<u8> {
        self.st.frame(msg)
    }

    fn send(&mut self, msg: &MavMessage) {
        self.st.send(msg)
    }

    fn send_raw(&self, bytes: &[u8]) {
        self.st.send_raw(bytes)
    }

    fn heartbeat(&mut self) {
        self.st.heartbeat()
    }

    /// Sign what we send with `key` (the service's signing).
    fn sign(&mut self, key: mavlink::SigningData) {
        self.st.signer = Some(Box::new(move |h, m| {
            morphlink::link::signing::encode_signed(&key, h, m)
        }));
    }

    /// Read what is there; queue the replies addressed to us (or to all).
    fn pump(&mut self) -> bool {
        let frames = self.st.recv();
        if frames.is_empty() {
            return false;
        }
        for f in frames {
            let (sys, comp) = (self.st.system_id, self.st.component_id);
            let to_us = |ts: u8, tc: u8| ts == sys && (tc == comp || tc == 0);
            let r = match &f.msg {
                Ok(MavMessage::HEARTBEAT(_)) => {
                    self.heartbeats += 1;
                    None
                }
                Ok(MavMessage::COMMAND_ACK(a)) if to_us(a.target_system, a.target_component) => {
                    Some(Reply::CommandAck(a.command as u16, a.result as u8))
                }
                Ok(MavMessage::MISSION_ACK(a)) if to_us(a.target_system, a.target_component) => {
                    Some(Reply::MissionAck(a.mavtype as u8))
                }
                Ok(MavMessage::MISSION_REQUEST_INT(r))
                    if to_us(r.target_system, r.target_component) =>
                {
                    Some(Reply::MissionRequest(r.seq))
                }
                Ok(MavMessage::PARAM_VALUE(v)) => {
                    Some(Reply::ParamValue(text(&v.param_id[..]), v.param_value))
                }
                Ok(MavMessage::PARAM_ERROR(e)) if to_us(e.target_system, e.target_component) => {
                    Some(Reply::ParamError(text(&e.param_id[..])))
                }
                Ok(MavMessage::STATUSTEXT(s)) => self.chunk(s),
                // A COMMAND_ACK for a command the dialect cannot name.
                Err(raw) => CommandAckView::from_payload(raw.msg_id, &raw.payload)
                    .filter(|a| to_us(a.target_system, a.target_component))
                    .map(|a| Reply::CommandAck(a.command, a.result)),
                _ => None,
            };
            if let Some(r) = r {
                self.queue.push_back(r);
            }
        }
        true
    }

    /// A STATUSTEXT chunk; the whole text once its last chunk is in
    /// (MAVLink 2 chunks share an id; the last is shorter than 50 bytes).
    fn chunk(&mut self, s: &STATUSTEXT_DATA) -> Option<Reply> {
        let b = &s.text[..];
        let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
        let piece = String::from_utf8_lossy(&b[..end]).into_owned();
        let whole = if s.id == 0 {
            piece
        } else {
            let mut acc = match self.partial.take() {
                Some((id, t)) if id == s.id => t,
                _ => String::new(),
            };
            acc.push_str(&piece);
            if end == b.len() {
                self.partial = Some((s.id, acc));
                return None;
            }
            acc
        };
        // Chunks cut at a space are padded with spaces.
        Some(Reply::Text(
            whole.split_whitespace().collect::<Vec<_>>().join(" "),
        ))
    }

    /// Replies until (and including) the first that `end` accepts.
    fn until(&mut self, mut end: impl FnMut(&Reply) -> bool) -> Vec<Reply> {
        let deadline = Instant::now() + Duration::from_secs_f64(WAIT);
        let mut got = Vec::new();
        loop {
            while let Some(r) = self.queue.pop_front() {
                let done = end(&r);
                got.push(r);
                if done {
                    return got;
                }
            }
            assert!(Instant::now() < deadline, "no end reply; got {got:?}");
            self.pump();
        }
    }

    /// Send our HEARTBEAT until the vehicle's `n`-th arrives (we are a
    /// telemetry peer once ours was heard).
    fn wait_heartbeats(&mut self, n: u32) {
        let deadline = Instant::now() + Duration::from_secs_f64(WAIT);
        let target = self.heartbeats + n;
        self.heartbeat();
        while self.heartbeats < target {
            assert!(Instant::now() < deadline, "no HEARTBEAT from the vehicle");
            self.pump();
        }
    }

    /// The sentinel: a read the service always answers, in order.
    fn sentinel(&mut self) {
        self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "TKO_ALT".into(),
        }));
    }

    /// Replies up to the sentinel's (which is left out).
    fn replies_to_sentinel(&mut self) -> Vec<Reply> {
        self.sentinel();
        let mut r = self.until(|r| matches!(r, Reply::ParamValue(n, _) if n == "TKO_ALT"));
        r.pop();
        r
    }

    fn upload(
        &mut self,
        items: &[MISSION_ITEM_INT_DATA],
        count: u16,
        mt: MavMissionType,
    ) -> Vec<Reply> {
        self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: 1,
            target_component: 1,
            mission_type: mt,
            opaque_id: 0,
        }));
        let mut all = Vec::new();
        loop {
            let got = self.until(|r| matches!(r, Reply::MissionRequest(_) | Reply::MissionAck(_)));
            let last = got.last().cloned();
            all.extend(got);
            match last {
                Some(Reply::MissionRequest(s)) => {
                    let mut it = items[(s as usize).min(items.len() - 1)].clone();
                    it.target_system = 1;
                    it.target_component = 1;
                    it.mission_type = mt;
                    self.send(&MavMessage::MISSION_ITEM_INT(it));
                }
                _ => return all,
            }
        }
    }

    fn download(&mut self) -> Vec<MissionItem> {
        self.send(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ));
        let deadline = Instant::now() + Duration::from_secs_f64(WAIT);
        let mut items: Vec<MissionItem> = Vec::new();
        let mut count = None;
        let comp = self.st.component_id;
        while Instant::now() < deadline {
            for f in self.st.recv() {
                match f.msg {
                    Ok(MavMessage::MISSION_COUNT(c))
                        if c.target_component == comp && count.is_none() =>
                    {
                        count = Some(c.count);
                    }
                    Ok(MavMessage::MISSION_ITEM_INT(d))
                        if d.target_component == comp && d.seq as usize == items.len() =>
                    {
                        items.push(item_from_int(&d));
                    }
                    _ => continue,
                }
                if count == Some(items.len() as u16) {
                    self.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                        target_system: 1,
                        target_component: 1,
                        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                        ..Default::default()
                    }));
                    return items;
                }
                let s = items.len() as u16;
                self.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq: s,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                }));
            }
        }
        panic!("download did not finish: {count:?}, {} items", items.len());
    }
}

// ---- inputs ----------------------------------------------------------------

fn long(command: MavCmd, p: [f32; 7], ts: u8, tc: u8) -> MavMessage {
    command_long(command, p, (ts, tc), 0)
}

fn p1(v: f32) -> [f32; 7] {
    [v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

fn p12(a: f32, b: f32) -> [f32; 7] {
    [a, b, 0.0, 0.0, 0.0, 0.0, 0.0]
}

fn p7(v: f32) -> [f32; 7] {
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, v]
}

/// A COMMAND_LONG (or COMMAND_INT) for a MAV_CMD id the dialect lacks.
fn raw_command(h: MavHeader, msg_id: u32, cmd: u16, ts: u8, tc: u8) -> Vec<u8> {
    let mut payload = vec![0u8; if msg_id == 76 { 33 } else { 35 }];
    payload[28..30].copy_from_slice(&cmd.to_le_bytes());
    payload[30] = ts;
    payload[31] = tc;
    encode_v2_raw(h, msg_id, crc_extra(msg_id), &payload)
}

fn param_set(name: &str, v: f32, tc: u8) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: v,
        target_system: 1,
        target_component: tc,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

fn local(seq: u16, command: MavCmd, p: [f32; 4], x: i32, y: i32, z: f32) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        x,
        y,
        z,
        seq,
        command,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        current: u8::from(seq == 0),
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

/// The mission held through every row: take-off, two legs of fixed
/// duration (planned in milliseconds), land.
fn base_mission() -> Vec<MISSION_ITEM_INT_DATA> {
    use MavCmd::*;
    let nan = f32::NAN;
    vec![
        local(0, MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, nan], 0, 0, -1.0),
        local(1, MAV_CMD_USER_2, [4.0, 0.0, 0.0, 0.0], 0, 0, 0.0),
        local(
            2,
            MAV_CMD_NAV_WAYPOINT,
            [0.0, 0.0, 0.0, nan],
            20_000,
            10_000,
            -1.5,
        ),
        local(3, MAV_CMD_USER_2, [4.0, 0.0, 0.0, 0.0], 0, 0, 0.0),
        local(
            4,
            MAV_CMD_NAV_WAYPOINT,
            [0.0, 0.0, 0.0, nan],
            0,
            20_000,
            -1.5,
        ),
        local(5, MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, nan], 0, 20_000, 0.0),
    ]
}

fn global(seq: u16, lat: i32, lon: i32) -> MISSION_ITEM_INT_DATA {
    let mut it = local(
        seq,
        MavCmd::MAV_CMD_NAV_WAYPOINT,
        [0.0, 0.0, 0.0, f32::NAN],
        lat,
        lon,
        2.0,
    );
    it.frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    it
}

/// The base mission with item `seq` changed by `f`.
fn with(seq: usize, f: impl FnOnce(&mut MISSION_ITEM_INT_DATA)) -> Vec<MISSION_ITEM_INT_DATA> {
    let mut m = base_mission();
    f(&mut m[seq]);
    m
}

// ---- the table -----------------------------------------------------------

enum Input {
    Msg(MavMessage),
    /// Built from our header (so the sender is the row's own component).
    Raw(fn(MavHeader) -> Vec<u8>),
    /// The same message sent twice, byte for byte.
    Twice(MavMessage),
    Upload(Vec<MISSION_ITEM_INT_DATA>, u16, MavMissionType),
}

struct Case {
    name: &'static str,
    input: Input,
    /// Exactly the replies up to the sentinel's (texts included), in order.
    expect: Vec<Reply>,
    /// A message id that reaches the FC (pass-through), if any.
    reaches_fc: Option<u32>,
    /// The sender's system id.
    sender: u8,
}

fn ack(cmd: MavCmd, r: MavResult) -> Reply {
    Reply::CommandAck(cmd as u16, r as u8)
}
fn txt(s: &str) -> Reply {
    Reply::Text(s.to_string())
}
fn mack(r: MavMissionResult) -> Reply {
    Reply::MissionAck(r as u8)
}

const DENIED: MavResult = MavResult::MAV_RESULT_DENIED;

fn case(name: &'static str, input: Input, expect: Vec<Reply>) -> Case {
    Case {
        name,
        input,
        expect,
        reaches_fc: None,
        sender: GCS_SYS,
    }
}

fn cmd_case(name: &'static str, c: MavCmd, p: [f32; 7], reason: &str) -> Case {
    case(
        name,
        Input::Msg(long(c, p, 1, 1)),
        vec![txt(&format!("{c:?} refused: {reason}")), ack(c, DENIED)],
    )
}

const NO_FC: &str = "refused: commands reach the FC only through this service";

fn bypass(name: &'static str, msg: MavMessage, answer: Option<Reply>, tc: Option<u8>) -> Case {
    let to = tc.map_or(String::new(), |c| format!(" to component {c}"));
    let mut expect = Vec::new();
    expect.extend(answer);
    expect.push(txt(&format!("{}{to} {NO_FC}", msg.message_name())));
    case(name, Input::Msg(msg), expect)
}

fn table() -> Vec<Case> {
    use MavCmd::*;
    use MavMissionResult::*;
    use MavMissionType::*;
    let nan = f32::NAN;
    let inf = f32::INFINITY;
    let mut t = vec![
        // -- who may command: the FC behind the service is not reachable --
        bypass(
            "ARM to component 2",
            long(MAV_CMD_COMPONENT_ARM_DISARM, p1(1.0), 1, 2),
            Some(ack(MAV_CMD_COMPONENT_ARM_DISARM, DENIED)),
            Some(2),
        ),
        bypass(
            "force DISARM (21196) to component 2",
            long(MAV_CMD_COMPONENT_ARM_DISARM, p12(0.0, 21196.0), 1, 2),
            Some(ack(MAV_CMD_COMPONENT_ARM_DISARM, DENIED)),
            Some(2),
        ),
        bypass(
            "PREFLIGHT_REBOOT_SHUTDOWN to component 2",
            long(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, p1(1.0), 1, 2),
            Some(ack(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, DENIED)),
            Some(2),
        ),
        bypass(
            "ARM to the companion's own FC-side component 191",
            long(MAV_CMD_COMPONENT_ARM_DISARM, p1(1.0), 1, 191),
            Some(ack(MAV_CMD_COMPONENT_ARM_DISARM, DENIED)),
            Some(191),
        ),
        bypass(
            "COMMAND_INT DO_REPOSITION to component 2",
            MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                command: MAV_CMD_DO_REPOSITION,
                target_system: 1,
                target_component: 2,
                ..Default::default()
            }),
            Some(ack(MAV_CMD_DO_REPOSITION, DENIED)),
            Some(2),
        ),
        bypass(
            "MISSION_COUNT to component 2",
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 3,
                target_system: 1,
                target_component: 2,
                ..Default::default()
            }),
            Some(mack(MAV_MISSION_DENIED)),
            Some(2),
        ),
        bypass(
            "MISSION_CLEAR_ALL to component 2",
            MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 2,
                mission_type: MAV_MISSION_TYPE_MISSION,
            }),
            Some(mack(MAV_MISSION_DENIED)),
            Some(2),
        ),
        bypass(
            "PARAM_SET to component 2",
            param_set("FS_GCS_ACT", 2.0, 2),
            None,
            Some(2),
        ),
        bypass(
            "SET_POSITION_TARGET_LOCAL_NED",
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system: 1,
                target_component: 1,
                z: -50.0,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        bypass(
            "SET_ATTITUDE_TARGET",
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                target_system: 1,
                target_component: 1,
                thrust: 1.0,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        bypass(
            "SET_ACTUATOR_CONTROL_TARGET (motors)",
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
                target_system: 1,
                target_component: 1,
                controls: [1.0; 8],
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        bypass(
            "RC_CHANNELS_OVERRIDE",
            MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
                target_system: 1,
                target_component: 1,
                chan3_raw: 2000,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        bypass(
            "MANUAL_CONTROL",
            MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
                target: 1,
                z: 1000,
                ..Default::default()
            }),
            None,
            None,
        ),
        bypass(
            "FILE_TRANSFER_PROTOCOL",
            MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        bypass(
            "GPS_INPUT (position injection)",
            MavMessage::GPS_INPUT(GPS_INPUT_DATA::default()),
            None,
            None,
        ),
        bypass(
            "REQUEST_DATA_STREAM (FC rates drive the control loop)",
            MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
                target_system: 1,
                target_component: 1,
                req_message_rate: 1,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
        // SET_MODE is the service's own (PX4 custom modes): a base mode
        // without the custom-mode flag is refused there, not forwarded.
        case(
            "SET_MODE without the custom-mode flag",
            Input::Msg(MavMessage::SET_MODE(SET_MODE_DATA {
                target_system: 1,
                custom_mode: 0,
                base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            })),
            // SAFETY_ARMED alone names no mode (PX4 would ACK it and do nothing).
            vec![txt(
                "Mode change refused: base mode 128 asks for no mode (no CUSTOM_MODE, AUTO or MANUAL_INPUT flag)",
            )],
        ),
        case(
            "SETUP_SIGNING (a key over the air)",
            Input::Msg(MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
                target_system: 1,
                target_component: 1,
                secret_key: [9; 32],
                ..Default::default()
            })),
            vec![txt(
                "SETUP_SIGNING refused: the key is set with --signing-key",
            )],
        ),
        case(
            "unknown message id 60000",
            Input::Raw(|h| encode_v2_raw(h, 60_000, 0, &[1, 2, 3, 4])),
            vec![],
        ),
        case(
            "unknown message ids in a junk datagram",
            Input::Raw(|h| {
                let mut d = b"\xfd\x05junk\xfe\x01".to_vec();
                d.extend(encode_v2_raw(h, 12_345, 7, &[0; 20]));
                d.extend(encode_v2_raw(h, 0x00ff_ffff, 7, &[0xff; 200]));
                d
            }),
            vec![],
        ),
        case(
            "COMMAND_LONG to another system",
            Input::Msg(long(MAV_CMD_COMPONENT_ARM_DISARM, p1(1.0), 7, 1)),
            vec![],
        ),
        case(
            "unknown MAV_CMD 60001 to the vehicle",
            Input::Raw(|h| raw_command(h, 76, 60_001, 1, 1)),
            vec![
                Reply::CommandAck(60_001, 3),
                txt("command 60001 not supported"),
            ],
        ),
        case(
            "unknown MAV_CMD 60002 as COMMAND_INT",
            Input::Raw(|h| raw_command(h, 75, 60_002, 1, 0)),
            vec![
                Reply::CommandAck(60_002, 3),
                txt("command 60002 not supported"),
            ],
        ),
        case(
            "unknown MAV_CMD 60003 to component 2",
            Input::Raw(|h| raw_command(h, 76, 60_003, 1, 2)),
            vec![
                Reply::CommandAck(60_003, 4),
                txt(&format!("message 76 to component 2 {NO_FC}")),
            ],
        ),
        Case {
            name: "a read to the FC's component goes on (control row)",
            input: Input::Msg(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 2,
            })),
            expect: vec![],
            reaches_fc: Some(21),
            sender: GCS_SYS,
        },
        // -- command parameters: NaN, ±inf, out of range -------------------
        cmd_case(
            "ARM with param1 NaN",
            MAV_CMD_COMPONENT_ARM_DISARM,
            p1(nan),
            "param1 (arm): NaN",
        ),
        cmd_case(
            "ARM with param1 2",
            MAV_CMD_COMPONENT_ARM_DISARM,
            p1(2.0),
            "param1 (arm): 2 is not one of [0.0, 1.0]",
        ),
        cmd_case(
            "ARM with param1 +inf",
            MAV_CMD_COMPONENT_ARM_DISARM,
            p1(inf),
            "param1 (arm): inf (not finite)",
        ),
        // NaN force is "unset" (MAVSDK sends NaN for what it leaves out):
        // a plain disarm. An infinity is no number at all.
        cmd_case(
            "DISARM with force +inf",
            MAV_CMD_COMPONENT_ARM_DISARM,
            p12(0.0, inf),
            "param2 (force): inf (not finite)",
        ),
        cmd_case(
            "take-off to 1e6 m",
            MAV_CMD_NAV_TAKEOFF,
            p7(1e6),
            "param7 (altitude): 1000000 outside [0, 120]",
        ),
        cmd_case(
            "take-off to +inf",
            MAV_CMD_NAV_TAKEOFF,
            p7(inf),
            "param7 (altitude): inf (not finite)",
        ),
        cmd_case(
            "take-off to -5 m",
            MAV_CMD_NAV_TAKEOFF,
            p7(-5.0),
            "param7 (altitude): -5 outside [0, 120]",
        ),
        cmd_case(
            "take-off to 121 m (TKO_ALT_MAX 120)",
            MAV_CMD_NAV_TAKEOFF,
            p7(121.0),
            "param7 (altitude): 121 outside [0, 120]",
        ),
        cmd_case(
            "take-off (NaN: default altitude) while disarmed",
            MAV_CMD_NAV_TAKEOFF,
            p7(nan),
            "not armed",
        ),
        cmd_case(
            "DO_SET_MODE custom mode NaN",
            MAV_CMD_DO_SET_MODE,
            p12(1.0, nan),
            "param2 (custom main mode): NaN",
        ),
        cmd_case(
            "DO_SET_MODE custom mode -5",
            MAV_CMD_DO_SET_MODE,
            p12(1.0, -5.0),
            "param2 (custom main mode): -5 outside [0, 255]",
        ),
        cmd_case(
            "DO_SET_MODE base mode -inf",
            MAV_CMD_DO_SET_MODE,
            p12(-inf, 4.0),
            "param1 (base mode): -inf (not finite)",
        ),
        cmd_case(
            "DO_SET_MISSION_CURRENT NaN",
            MAV_CMD_DO_SET_MISSION_CURRENT,
            p1(nan),
            "param1 (item): NaN",
        ),
        cmd_case(
            "DO_SET_MISSION_CURRENT 2.5",
            MAV_CMD_DO_SET_MISSION_CURRENT,
            p1(2.5),
            "param1 (item): 2.5 is not a whole number in [0, 65535]",
        ),
        cmd_case(
            "MISSION_START first item +inf",
            MAV_CMD_MISSION_START,
            p1(inf),
            "param1 (first item): inf (not finite)",
        ),
        cmd_case(
            "MISSION_START first item 99",
            MAV_CMD_MISSION_START,
            p1(99.0),
            "first item 99 is not in the mission (items 0..5)",
        ),
        cmd_case(
            "REQUEST_MESSAGE id NaN",
            MAV_CMD_REQUEST_MESSAGE,
            p1(nan),
            "param1 (message id): NaN",
        ),
        cmd_case(
            "REQUEST_MESSAGE id 1e9",
            MAV_CMD_REQUEST_MESSAGE,
            p1(1e9),
            "param1 (message id): 1000000000 outside [0, 16777215]",
        ),
        case(
            "REQUEST_MESSAGE of a message the vehicle does not send",
            Input::Msg(long(MAV_CMD_REQUEST_MESSAGE, p1(9999.0), 1, 1)),
            vec![
                txt("MAV_CMD_REQUEST_MESSAGE not supported"),
                ack(MAV_CMD_REQUEST_MESSAGE, MavResult::MAV_RESULT_UNSUPPORTED),
            ],
        ),
        case(
            "PREFLIGHT_REBOOT_SHUTDOWN to the vehicle",
            Input::Msg(long(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, p1(1.0), 1, 1)),
            vec![
                txt("MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN not supported"),
                ack(
                    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                    MavResult::MAV_RESULT_UNSUPPORTED,
                ),
            ],
        ),
        // -- rate abuse --------------------------------------------------
        cmd_case(
            "SET_MESSAGE_INTERVAL HEARTBEAT -1 (off for everyone)",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(0.0, -1.0),
            "HEARTBEAT stays at 1 Hz or faster: all ground stations share it",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL HEARTBEAT every 5 s",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(0.0, 5e6),
            "HEARTBEAT stays at 1 Hz or faster: all ground stations share it",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL (NaN, NaN)",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(nan, nan),
            "param1 (message id): NaN",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL ATTITUDE every 1 us",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(30.0, 1.0),
            "interval 1 us is shorter than 4000 us (250 Hz)",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL ATTITUDE +inf",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(30.0, inf),
            "param2 (interval): inf (not finite)",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL -7",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(30.0, -7.0),
            "param2 (interval): -7 outside [-1, 10000000]",
        ),
        cmd_case(
            "SET_MESSAGE_INTERVAL of no stream",
            MAV_CMD_SET_MESSAGE_INTERVAL,
            p12(9999.0, 1e6),
            "message 9999 is not a stream of this vehicle",
        ),
        // -- duplicates ------------------------------------------------
        case(
            "the same COMMAND_LONG datagram twice: acted on once, ACKed twice",
            Input::Twice(long(MAV_CMD_NAV_TAKEOFF, p7(2.0), 1, 1)),
            vec![
                txt("MAV_CMD_NAV_TAKEOFF refused: not armed"),
                ack(MAV_CMD_NAV_TAKEOFF, DENIED),
                ack(MAV_CMD_NAV_TAKEOFF, DENIED),
            ],
        ),
        // -- parameters ------------------------------------------------
        case(
            "PARAM_SET of an unknown name",
            Input::Msg(param_set("NOPE_NOT_HERE", 1.0, 1)),
            vec![
                Reply::ParamError("NOPE_NOT_HERE".into()),
                txt("PARAM_SET refused: no parameter \"NOPE_NOT_HERE\""),
            ],
        ),
        case(
            "PARAM_SET NaN",
            Input::Msg(param_set("TKO_SPEED", nan, 1)),
            vec![
                Reply::ParamValue("TKO_SPEED".into(), 0.5),
                txt("TKO_SPEED = NaN: not a finite number"),
            ],
        ),
        case(
            "PARAM_SET -inf",
            Input::Msg(param_set("TKO_SPEED", -inf, 1)),
            vec![
                Reply::ParamValue("TKO_SPEED".into(), 0.5),
                txt("TKO_SPEED = -inf: not a finite number"),
            ],
        ),
        case(
            "PARAM_SET out of range",
            Input::Msg(param_set("TKO_ALT_MAX", 1e9, 1)),
            vec![
                Reply::ParamValue("TKO_ALT_MAX".into(), 120.0),
                txt("TKO_ALT_MAX = 1000000000: outside [0.2, 1000]"),
            ],
        ),
        case(
            "PARAM_SET 2.5 to an integer parameter",
            Input::Msg(param_set("MIS_MAX_ITEMS", 2.5, 1)),
            vec![
                Reply::ParamValue("MIS_MAX_ITEMS".into(), 500.0),
                txt("MIS_MAX_ITEMS = 2.5: must be a whole number"),
            ],
        ),
        case(
            "PARAM_REQUEST_READ index 9999",
            Input::Msg(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: 9999,
                target_system: 1,
                target_component: 1,
                param_id: "".into(),
            })),
            vec![Reply::ParamError("".into())],
        ),
        // -- missions: counts, FENCE/RALLY/ALL, numbers in every field -----
        case(
            "MISSION_COUNT 65535",
            Input::Upload(vec![], 65_535, MAV_MISSION_TYPE_MISSION),
            vec![
                mack(MAV_MISSION_NO_SPACE),
                txt("mission upload refused: 65535 items, at most 500 fit"),
            ],
        ),
        case(
            "MISSION_COUNT 501 (MIS_MAX_ITEMS 500)",
            Input::Upload(vec![], 501, MAV_MISSION_TYPE_MISSION),
            vec![
                mack(MAV_MISSION_NO_SPACE),
                txt("mission upload refused: 501 items, at most 500 fit"),
            ],
        ),
        case(
            "MISSION_COUNT for a FENCE",
            Input::Upload(vec![], 3, MAV_MISSION_TYPE_FENCE),
            vec![mack(MAV_MISSION_UNSUPPORTED)],
        ),
        case(
            "MISSION_COUNT for RALLY points",
            Input::Upload(vec![], 3, MAV_MISSION_TYPE_RALLY),
            vec![mack(MAV_MISSION_UNSUPPORTED)],
        ),
        case(
            "MISSION_COUNT for ALL",
            Input::Upload(vec![], 3, MAV_MISSION_TYPE_ALL),
            vec![mack(MAV_MISSION_UNSUPPORTED)],
        ),
        case(
            "MISSION_CLEAR_ALL of the FENCE",
            Input::Msg(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MAV_MISSION_TYPE_FENCE,
            })),
            vec![mack(MAV_MISSION_UNSUPPORTED)],
        ),
        case(
            "MISSION_ITEM_INT with no upload running",
            Input::Msg(MavMessage::MISSION_ITEM_INT(base_mission()[2].clone())),
            vec![],
        ),
    ];
    // Only listed ground stations command (GCS_SYSID_*); the others still
    // read. Then a commanding message passed on by FWD_MSG_ID_*.
    let not_allowed = |m: &str| {
        txt(&format!(
            "{m} refused: system 255 may not command (GCS_SYSID_*)"
        ))
    };
    let mut rows = vec![
        case(
            "GCS_SYSID_1 = 254: only system 254 commands",
            Input::Msg(param_set("GCS_SYSID_1", OTHER_SYS as f32, 1)),
            vec![Reply::ParamValue("GCS_SYSID_1".into(), 254.0)],
        ),
        case(
            "ARM from an unlisted system",
            Input::Msg(long(MAV_CMD_COMPONENT_ARM_DISARM, p1(1.0), 1, 1)),
            vec![
                ack(MAV_CMD_COMPONENT_ARM_DISARM, DENIED),
                not_allowed("COMMAND_LONG"),
            ],
        ),
        case(
            "MISSION_CLEAR_ALL from an unlisted system",
            Input::Msg(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MAV_MISSION_TYPE_MISSION,
            })),
            vec![mack(MAV_MISSION_DENIED), not_allowed("MISSION_CLEAR_ALL")],
        ),
        case(
            "MISSION_COUNT 0 (clear) from an unlisted system",
            Input::Upload(vec![], 0, MAV_MISSION_TYPE_MISSION),
            vec![mack(MAV_MISSION_DENIED), not_allowed("MISSION_COUNT")],
        ),
        case(
            "PARAM_SET from an unlisted system",
            Input::Msg(param_set("GCS_SYSID_1", 0.0, 1)),
            vec![
                Reply::ParamValue("GCS_SYSID_1".into(), 254.0),
                not_allowed("PARAM_SET"),
            ],
        ),
        case(
            "pass-through from an unlisted system",
            Input::Msg(long(MAV_CMD_COMPONENT_ARM_DISARM, p1(1.0), 1, 2)),
            vec![
                ack(MAV_CMD_COMPONENT_ARM_DISARM, DENIED),
                not_allowed("COMMAND_LONG"),
            ],
        ),
        Case {
            sender: OTHER_SYS,
            ..case(
                "FWD_MSG_ID_1 = 84 set by the listed system",
                Input::Msg(param_set("FWD_MSG_ID_1", 84.0, 1)),
                vec![Reply::ParamValue("FWD_MSG_ID_1".into(), 84.0)],
            )
        },
        Case {
            sender: OTHER_SYS,
            reaches_fc: Some(84),
            ..case(
                "SET_POSITION_TARGET_LOCAL_NED on the pass-through list",
                Input::Msg(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                    SET_POSITION_TARGET_LOCAL_NED_DATA {
                        target_system: 1,
                        target_component: 1,
                        type_mask: PositionTargetTypemask::all(),
                        ..Default::default()
                    },
                )),
                vec![],
            )
        },
        Case {
            sender: OTHER_SYS,
            ..case(
                "FWD_MSG_ID_1 = 0 and GCS_SYSID_1 = 0: back to the defaults",
                Input::Msg(param_set("FWD_MSG_ID_1", 0.0, 1)),
                vec![Reply::ParamValue("FWD_MSG_ID_1".into(), 0.0)],
            )
        },
        Case {
            sender: OTHER_SYS,
            ..case(
                "GCS_SYSID_1 = 0: any system commands again",
                Input::Msg(param_set("GCS_SYSID_1", 0.0, 1)),
                vec![Reply::ParamValue("GCS_SYSID_1".into(), 0.0)],
            )
        },
        bypass(
            "SET_POSITION_TARGET_LOCAL_NED after the list is empty again",
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
            None,
            Some(1),
        ),
    ];
    t.append(&mut rows);
    // Uploads whose one bad item must refuse the whole mission (the
    // expected texts name the item).
    let uploads: Vec<(
        &'static str,
        Vec<MISSION_ITEM_INT_DATA>,
        MavMissionResult,
        &'static str,
    )> = vec![
        (
            "waypoint param2 +inf",
            with(2, |i| i.param2 = f32::INFINITY),
            MAV_MISSION_INVALID_PARAM2,
            "mission refused: item 2: param2 is inf (not finite)",
        ),
        (
            "waypoint param3 -inf",
            with(2, |i| i.param3 = f32::NEG_INFINITY),
            MAV_MISSION_INVALID_PARAM3,
            "mission refused: item 2: param3 is -inf (not finite)",
        ),
        (
            "waypoint param1 (hold) +inf",
            with(4, |i| i.param1 = f32::INFINITY),
            MAV_MISSION_INVALID_PARAM1,
            "mission refused: item 4: param1 is inf (not finite)",
        ),
        (
            "waypoint param4 (yaw) -inf",
            with(4, |i| i.param4 = f32::NEG_INFINITY),
            MAV_MISSION_INVALID_PARAM4,
            "mission refused: item 4: param4 is -inf (not finite)",
        ),
        (
            "waypoint z +inf",
            with(2, |i| i.z = f32::INFINITY),
            MAV_MISSION_INVALID_PARAM7,
            "mission refused: item 2: z is inf (not finite)",
        ),
        (
            "take-off z NaN",
            with(0, |i| i.z = f32::NAN),
            MAV_MISSION_INVALID_PARAM7,
            "mission refused: item 0: z is NaN",
        ),
        (
            "leg duration +inf",
            with(1, |i| i.param1 = f32::INFINITY),
            MAV_MISSION_INVALID_PARAM1,
            "mission refused: item 1: param1 is inf (not finite)",
        ),
        (
            "leg duration NaN",
            with(1, |i| i.param1 = f32::NAN),
            MAV_MISSION_INVALID_PARAM1,
            "mission refused: item 1: param1 is NaN",
        ),
        (
            "latitude 91 degrees",
            {
                let mut m = base_mission();
                m[2] = global(2, 910_000_000, 85_455_940);
                m
            },
            MAV_MISSION_INVALID_PARAM5_X,
            "mission refused: item 2: lat 91 outside +-90",
        ),
        (
            "longitude 181 degrees",
            {
                let mut m = base_mission();
                m[2] = global(2, 473_977_420, 1_810_000_000);
                m
            },
            MAV_MISSION_INVALID_PARAM6_Y,
            "mission refused: item 2: lon 181 outside +-180",
        ),
        (
            "a waypoint 1,000 km away",
            {
                let mut m = base_mission();
                m[2] = global(2, 563_977_420, 85_455_940);
                m
            },
            MAV_MISSION_INVALID,
            "mission refused: item 2: 1000754.34 m from home > 10000 m",
        ),
        (
            "corridor half-width -inf",
            with(1, |i| {
                i.command = MavCmd::MAV_CMD_USER_1;
                i.param1 = f32::NEG_INFINITY;
            }),
            MAV_MISSION_INVALID_PARAM1,
            "mission refused: item 1: param1 is -inf (not finite)",
        ),
        (
            "arm length NaN is free, arm length +inf is not",
            with(3, |i| {
                i.command = MavCmd::MAV_CMD_USER_3;
                i.param1 = f32::INFINITY;
            }),
            MAV_MISSION_INVALID_PARAM1,
            "mission refused: item 3: param1 is inf (not finite)",
        ),
    ];
    for (name, items, code, reason) in uploads {
        let n = items.len() as u16;
        let mut expect: Vec<Reply> = (0..n).map(Reply::MissionRequest).collect();
        if !reason.is_empty() {
            expect.push(txt(reason));
        }
        expect.push(mack(code));
        t.push(case(
            name,
            Input::Upload(items, n, MAV_MISSION_TYPE_MISSION),
            expect,
        ));
    }
    t
}

/// A row's replies match: texts given as "" in the table match any text
/// (the interpreter's own wording, checked in its unit tests), and the
/// mission interpreter's texts come in any position before the ACK.
fn matches(expect: &[Reply], got: &[Reply]) -> bool {
    expect.len() == got.len()
        && expect.iter().zip(got).all(|(e, g)| match (e, g) {
            (Reply::Text(e), Reply::Text(_)) if e.is_empty() => true,
            (Reply::ParamValue(n, v), Reply::ParamValue(m, w)) => {
                n == m && (v == w || (v.is_nan() && w.is_nan()))
            }
            _ => e == g,
        })
}

fn run_row(rig: &Rig, g: &mut Gcs, c: &Case, mission: &[MissionItem]) -> Result<(), String> {
    let before = rig.foreign_at_fc().len();
    let got = match &c.input {
        Input::Msg(m) => {
            g.send(m);
            g.replies_to_sentinel()
        }
        Input::Twice(m) => {
            let f = g.frame(m);
            g.send_raw(&f);
            g.send_raw(&f);
            g.replies_to_sentinel()
        }
        Input::Raw(build) => {
            let h = g.header();
            g.send_raw(&build(h));
            g.replies_to_sentinel()
        }
        Input::Upload(items, n, mt) => {
            let mut r = g.upload(items, *n, *mt);
            r.extend(g.replies_to_sentinel());
            r
        }
    };
    if !matches(&c.expect, &got) {
        return Err(format!("replies {got:?}, expected {:?}", c.expect));
    }
    // What reached the FC from the ground station in this row.
    rig.barrier(g);
    let mut foreign: Vec<u32> = rig.foreign_at_fc()[before..].iter().map(|f| f.3).collect();
    foreign.pop(); // the barrier
    let want: Vec<u32> = c.reaches_fc.into_iter().collect();
    if foreign != want {
        return Err(format!(
            "frames from the GCS at the FC: {foreign:?}, expected {want:?}"
        ));
    }
    let now = g.download();
    if now.len() != mission.len() || now.iter().zip(mission).any(|(a, b)| !same(a, b)) {
        return Err(format!("mission changed: {now:?}"));
    }
    Ok(())
}

fn same(a: &MissionItem, b: &MissionItem) -> bool {
    let eq = |x: f64, y: f64| x == y || (x.is_nan() && y.is_nan());
    a.seq == b.seq
        && a.frame == b.frame
        && a.command == b.command
        && a.params.iter().zip(&b.params).all(|(x, y)| eq(*x, *y))
        && eq(a.x, b.x)
        && eq(a.y, b.y)
        && eq(a.z, b.z)
}

#[test]
fn hostile_table() {
    let d = dir("table");
    let rig = Rig::start(serve_config(&d, None), true);
    let mut g = Gcs::new(rig.gcs_addr);
    g.wait_heartbeats(1);
    let base = base_mission();
    let got = g.upload(
        &base,
        base.len() as u16,
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    assert_eq!(
        got.iter().rev().find(|r| matches!(r, Reply::MissionAck(_))),
        Some(&mack(MavMissionResult::MAV_MISSION_ACCEPTED)),
        "{got:?}"
    );
    let _ = g.replies_to_sentinel();
    let mission: Vec<MissionItem> = base.iter().map(item_from_int).collect();
    assert!(g.download().iter().zip(&mission).all(|(a, b)| same(a, b)));
    let rows = table();
    let mut failed = Vec::new();
    for (i, c) in rows.iter().enumerate() {
        // Each row is a sender of its own (component 100 + row): per-sender
        // state (de-dup, text rate limits) never carries over.
        g.st.component_id = 100 + i as u8;
        g.st.system_id = c.sender;
        if let Err(e) = run_row(&rig, &mut g, c, &mission) {
            failed.push(format!("row {i} \"{}\": {e}", c.name));
        }
    }
    eprintln!(
        "hostile table: {} rows, {} passed",
        rows.len(),
        rows.len() - failed.len()
    );
    assert!(rows.len() >= 60, "{} rows", rows.len());
    assert!(
        failed.is_empty(),
        "{} failed:\n{}",
        failed.len(),
        failed.join("\n")
    );
    // The tlog never holds SETUP_SIGNING (it carries a key).
    rig.stop();
    let tlog = std::fs::read(d.join("serve.tlog")).unwrap();
    let recs = morphlink::link::tlog::read_tlog(&tlog).unwrap();
    assert!(!recs.is_empty());
    assert!(recs
        .iter()
        .all(|r| r.frame.get(7..10) != Some(&[0, 1, 0][..])));
    let _ = std::fs::remove_dir_all(&d);
}

/// Signing abuse, end to end: an unsigned listener gets no telemetry, a bad
/// signature and a replay are dropped, and a PARAM_SET captured before a
/// restart is still a replay after it (the timestamps were saved).
#[test]
fn signing_abuse_and_replay_after_restart() {
    use mavlink::{SigningConfig, SigningData};
    let d = dir("signing");
    let key_file = d.join("key.txt");
    std::fs::write(&key_file, "hostile tests").unwrap();
    let key = morphlink::link::signing::load_key(&key_file).unwrap();
    let cfg = || serve_config(&d, Some(key_file.clone()));
    let signer = || SigningData::from_config(SigningConfig::new(key, 1, true, false));
    let rig = Rig::start(cfg(), false);
    let mut g = Gcs::new(rig.gcs_addr);
    g.sign(signer());
    // An unsigned peer that only sends HEARTBEATs.
    let mut spy = Gcs::new(rig.gcs_addr);
    spy.st.component_id = 66;
    spy.heartbeat();
    g.wait_heartbeats(2);
    spy.heartbeat();
    g.wait_heartbeats(2);
    while spy.pump() {}
    assert_eq!(spy.heartbeats, 0, "telemetry reached an unsigned peer");
    assert!(spy.queue.is_empty(), "{:?}", spy.queue);
    // A signed PARAM_SET, captured on the way.
    let captured = g.frame(&param_set("TKO_SPEED", 0.7, 1));
    g.send_raw(&captured);
    assert_eq!(
        g.replies_to_sentinel(),
        vec![Reply::ParamValue("TKO_SPEED".into(), 0.7)]
    );
    g.send(&param_set("TKO_SPEED", 0.5, 1));
    assert_eq!(
        g.replies_to_sentinel(),
        vec![Reply::ParamValue("TKO_SPEED".into(), 0.5)]
    );
    // Replayed now: dropped (no PARAM_VALUE before the sentinel's).
    g.send_raw(&captured);
    assert_eq!(g.replies_to_sentinel(), vec![]);
    // A wrong key: dropped.
    let wrong = SigningData::from_config(SigningConfig::new([3; 32], 1, true, false));
    let h = g.header();
    g.send_raw(&morphlink::link::signing::encode_signed(
        &wrong,
        h,
        &param_set("TKO_SPEED", 0.9, 1),
    ));
    assert_eq!(g.replies_to_sentinel(), vec![]);
    // SETUP_SIGNING, signed: refused, with a reason.
    g.send(&MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
        target_system: 1,
        target_component: 1,
        secret_key: [5; 32],
        ..Default::default()
    }));
    assert_eq!(
        g.replies_to_sentinel(),
        vec![txt(
            "SETUP_SIGNING refused: the key is set with --signing-key"
        )]
    );
    rig.stop();
    let state = std::fs::read_to_string(d.join("params.signing.toml")).unwrap();
    assert!(state.contains("[links.\"udpin:127.0.0.1:0\"]"), "{state}");

    // Restarted with the same files: the captured frame is still a replay.
    let rig = Rig::start(cfg(), false);
    let mut g = Gcs::new(rig.gcs_addr);
    g.st.component_id = 191;
    g.sign(signer());
    g.wait_heartbeats(1);
    let attacker = Gcs::new(rig.gcs_addr);
    attacker.send_raw(&captured);
    assert_eq!(g.replies_to_sentinel(), vec![]);
    g.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "TKO_SPEED".into(),
    }));
    assert_eq!(
        g.until(|r| matches!(r, Reply::ParamValue(n, _) if n == "TKO_SPEED")),
        vec![Reply::ParamValue("TKO_SPEED".into(), 0.5)],
        "the replayed PARAM_SET must not apply"
    );
    rig.stop();
    let tlog = std::fs::read(d.join("serve.tlog")).unwrap();
    let recs = morphlink::link::tlog::read_tlog(&tlog).unwrap();
    assert!(recs
        .iter()
        .all(|r| r.frame.get(7..10) != Some(&[0, 1, 0][..])));
    let _ = std::fs::remove_dir_all(&d);
}

/// Peers: 40 source ports, one valid request each, are each answered (the
/// table keeps 16, the longest silent go), none
/// gets telemetry, and the ground station that sends HEARTBEATs keeps it.
#[test]
fn many_source_ports_get_replies_but_no_telemetry() {
    let d = dir("peers");
    let rig = Rig::start(serve_config(&d, None), false);
    let mut g = Gcs::new(rig.gcs_addr);
    g.wait_heartbeats(1);
    let mut others: Vec<Gcs> = (0..40)
        .map(|i| {
            let mut o = Gcs::new(rig.gcs_addr);
            o.st.component_id = 10 + i;
            o.st.beats = false;
            o
        })
        .collect();
    for o in &mut others {
        // Answered while it is among the 16 newest peers.
        o.sentinel();
        let r = o.until(|r| matches!(r, Reply::ParamValue(n, _) if n == "TKO_ALT"));
        assert_eq!(r.len(), 1, "{r:?}");
        // The station keeps talking, so it is never the longest silent.
        g.heartbeat();
    }
    // Two vehicle heartbeats later (≥ 1 s of telemetry at the station),
    // the others have had none.
    g.wait_heartbeats(2);
    for o in &mut others {
        while o.pump() {}
        assert_eq!(o.heartbeats, 0);
    }
    rig.stop();
    let _ = std::fs::remove_dir_all(&d);
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// A flood of 20,000 datagrams/s from 3 sockets for 10 s (junk, unknown
/// ids, refused commands, requests), bounded in count: the service still answers, nothing reached the FC, the
/// mission is intact; prints the rate and memory (docs/reliability.md).
/// `cargo test --release --test hostile -- --ignored --nocapture flood`
#[test]
#[ignore = "a measurement: run by hand"]
fn flood() {
    let d = dir("flood");
    let rig = Rig::start(serve_config(&d, None), true);
    let mut g = Gcs::new(rig.gcs_addr);
    g.wait_heartbeats(1);
    let base = base_mission();
    g.upload(
        &base,
        base.len() as u16,
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    let _ = g.replies_to_sentinel();
    let mission: Vec<MissionItem> = base.iter().map(item_from_int).collect();
    let rss0 = rss_kib();
    // 20,000 datagrams/s from 3 sockets for 10 s.
    const RATE: f64 = 20_000.0 / 3.0;
    const PER_SOCKET: usize = 66_667;
    let start = Instant::now();
    let senders: Vec<_> = (0..3u8)
        .map(|k| {
            let to = rig.gcs_addr;
            std::thread::spawn(move || {
                let s = UdpSocket::bind("127.0.0.1:0").unwrap();
                s.connect(to).unwrap();
                let h = |seq: usize| MavHeader {
                    system_id: 200 + k as u32,
                    component_id: 1,
                    sequence: seq as u8,
                };
                let frames = [
                    b"\xfd\x09 junk junk junk junk".to_vec(),
                    encode_v2_raw(h(1), 60_000, 0, &[1; 40]),
                    encode_v2(
                        h(2),
                        &long(
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                            p12(0.0, 21196.0),
                            1,
                            2,
                        ),
                    ),
                    encode_v2(
                        h(3),
                        &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                            param_index: 0,
                            target_system: 1,
                            target_component: 1,
                            param_id: "".into(),
                        }),
                    ),
                ];
                // Paced: RATE per socket (load generation, not a check).
                let t0 = Instant::now();
                for i in 0..PER_SOCKET {
                    let _ = s.send(&frames[i % frames.len()]);
                    if i % 64 == 0 {
                        let due = t0 + Duration::from_secs_f64(i as f64 / RATE);
                        if let Some(wait) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(wait);
                        }
                    }
                }
            })
        })
        .collect();
    for s in senders {
        s.join().unwrap();
    }
    let sent_s = start.elapsed().as_secs_f64();
    // Ask until answered, as a ground station retries: while the service
    // works through the backlog the kernel drops what does not fit its
    // socket buffer, a request included.
    let deadline = Instant::now() + Duration::from_secs(60);
    'answered: loop {
        assert!(Instant::now() < deadline, "no answer after the flood");
        g.sentinel();
        let asked = Instant::now();
        while asked.elapsed() < Duration::from_millis(500) {
            g.pump();
            if g.queue
                .iter()
                .any(|r| matches!(r, Reply::ParamValue(n, _) if n == "TKO_ALT"))
            {
                break 'answered;
            }
        }
    }
    let answered_s = start.elapsed().as_secs_f64();
    g.queue.clear();
    let rss1 = rss_kib();
    rig.barrier(&mut g);
    let foreign: Vec<_> = rig
        .foreign_at_fc()
        .into_iter()
        .filter(|f| f.0 != GCS_SYS)
        .collect();
    assert!(foreign.is_empty(), "{foreign:?}");
    let now = g.download();
    assert!(now.len() == mission.len() && now.iter().zip(&mission).all(|(a, b)| same(a, b)));
    eprintln!(
        "flood: {} datagrams from 3 sockets in {sent_s:.1} s ({:.0}/s); answered at \
         {answered_s:.1} s; nothing at the FC; mission intact; RSS {} -> {} KiB",
        3 * PER_SOCKET,
        3.0 * PER_SOCKET as f64 / sent_s,
        rss0,
        rss1
    );
    rig.stop();
    let _ = std::fs::remove_dir_all(&d);
}
