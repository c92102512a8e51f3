//! The test rig of the service benchmarks: `morphlink serve` and
//! `morphlink-sitl` as child processes (the release binaries), a ground
//! station client on a plain UDP socket, a timestamping relay between the
//! SITL and the service's FC port, a GCS flood, and the generated missions.
//!
//! Shared by `benches/serve.rs` (60 s latency runs, memory),
//! `benches/serve_upload.rs` (criterion) and `benches/serve_load.rs`; each
//! uses a different subset (a library module, so no dead-code allowance).

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::Station;
use mavlink::dialects::common::{
    GpsFixType, MavAutopilot, MavCmd, MavMessage, MavMissionResult, MavMissionType, MavResult,
    MavType, COMMAND_LONG_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA, PARAM_REQUEST_READ_DATA,
    SYSTEM_TIME_DATA, VFR_HUD_DATA,
};
use mavlink::MavHeader;
use morphlink::gcs::command::command_long;
use morphlink::gcs::mission_protocol::{item_to_int, mission_count};
use morphlink::link::frame::{encode_v2, parse_datagram};
use morphlink::link::Parsed;
use morphlink::mission::{cmd, frame, GeoPoint, MissionItem};

// ---- binaries and processes --------------------------------------------

/// The repository (this crate lives in `tests/common`).
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The release binaries (`cargo build --release --workspace`), or those in
/// `MORPHLINK_BIN_DIR`.
pub struct Bins {
    pub morphlink: PathBuf,
    pub sitl: PathBuf,
}

impl Bins {
    pub fn find() -> Result<Bins, String> {
        let dir = std::env::var_os("MORPHLINK_BIN_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| repo().join("target/release"));
        let b = Bins {
            morphlink: dir.join("morphlink"),
            sitl: dir.join("morphlink-sitl"),
        };
        for p in [&b.morphlink, &b.sitl] {
            if !p.exists() {
                return Err(format!(
                    "{} missing: run `cargo build --release --workspace` first (or set MORPHLINK_BIN_DIR)",
                    p.display()
                ));
            }
        }
        Ok(b)
    }
}

/// A directory for the children's logs, one per bench process.
pub fn scratch_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("morphlink-serve-bench-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&d);
    d
}

/// `morphlink serve` on free loopback ports (learnt from its LISTEN lines).
pub struct Serve {
    child: Child,
    pub gcs: SocketAddr,
    pub fc: SocketAddr,
    pub log: PathBuf,
}

impl Serve {
    pub fn start(bins: &Bins, extra: &[&str]) -> Result<Serve, String> {
        let log = scratch_dir().join(format!("serve-{}.log", unique()));
        let err = std::fs::File::create(&log).map_err(|e| e.to_string())?;
        let mut child = Command::new(&bins.morphlink)
            .args([
                "serve",
                "--gcs",
                "udpin:127.0.0.1:0",
                "--fc",
                "udpin:127.0.0.1:0",
            ])
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(err)
            .spawn()
            .map_err(|e| format!("{}: {e}", bins.morphlink.display()))?;
        let mut lines = BufReader::new(child.stdout.take().ok_or("no stdout")?).lines();
        let mut addrs = HashMap::new();
        for _ in 0..2 {
            let l = lines
                .next()
                .ok_or("serve exited before its LISTEN lines")?
                .map_err(|e| e.to_string())?;
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() < 4 || f[0] != "LISTEN" {
                return Err(format!("unexpected line from serve: {l}"));
            }
            let a: SocketAddr = f[3].parse().map_err(|e| format!("{l}: {e}"))?;
            addrs.insert(f[1].to_string(), a);
        }
        // Keep reading stdout so a later line never meets a closed pipe.
        std::thread::spawn(move || for _ in lines {});
        Ok(Serve {
            child,
            gcs: addrs["gcs"],
            fc: addrs["fc"],
            log,
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn memory(&self) -> Option<Memory> {
        Memory::of(self.pid())
    }

    /// User + system CPU time so far, s.
    pub fn cpu_seconds(&self) -> Option<f64> {
        cpu_seconds(self.pid())
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn unique() -> u64 {
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

/// `morphlink-sitl` in real time (`--speed 1`), sending to `fc`.
pub struct Sitl {
    child: Child,
    pub log: PathBuf,
}

impl Sitl {
    pub fn start(bins: &Bins, fc: SocketAddr, extra: &[&str]) -> Result<Sitl, String> {
        let log = scratch_dir().join(format!("sitl-{}.log", unique()));
        let err = std::fs::File::create(&log).map_err(|e| e.to_string())?;
        let child = Command::new(&bins.sitl)
            .args(["--fc", &format!("udpout:{fc}"), "--speed", "1"])
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .map_err(|e| format!("{}: {e}", bins.sitl.display()))?;
        Ok(Sitl { child, log })
    }

    /// Wait up to `timeout` for a clean exit (after a shutdown command)
    /// and return its `SUMMARY` line; kill it otherwise.
    pub fn finish(mut self, timeout: Duration) -> Option<String> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                let text = std::fs::read_to_string(&self.log).ok()?;
                return text
                    .lines()
                    .find(|l| l.starts_with("SUMMARY "))
                    .map(|l| l[8..].to_string());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// VmRSS and VmHWM of a process, kB.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Memory {
    pub rss_kb: u64,
    pub hwm_kb: u64,
}

impl Memory {
    pub fn of(pid: u32) -> Option<Memory> {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let field = |name: &str| {
            s.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        };
        Some(Memory {
            rss_kb: field("VmRSS:")?,
            hwm_kb: field("VmHWM:")?,
        })
    }
}

/// utime + stime of a process, s (clock ticks of 1/100 s, Linux's USER_HZ).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) start at ')'.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}

/// The 1-minute load average and the machine, for the report.
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    let n = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{n} × {cpu}")
}

// ---- ground station ----------------------------------------------------

/// A ground station on one UDP socket: MAVLink 2 through the `mavlink`
/// crate's messages (framing by `morphlink::link::frame`).
pub struct Gcs(Station);

impl std::ops::Deref for Gcs {
    type Target = Station;
    fn deref(&self) -> &Station {
        &self.0
    }
}

impl Gcs {
    pub fn connect(to: SocketAddr, system_id: u8) -> Result<Gcs, String> {
        let mut st = Station::connect(to, Duration::from_millis(50)).map_err(|e| e.to_string())?;
        st.system_id = system_id;
        let mut g = Gcs(st);
        g.wait(10.0, |m| {
            matches!(m, MavMessage::HEARTBEAT(_)).then_some(())
        })
        .ok_or("no HEARTBEAT from serve within 10 s")?;
        Ok(g)
    }

    pub fn send(&mut self, msg: &MavMessage) {
        self.0.send(msg)
    }

    /// The first message within `secs` for which `pick` says `Some`;
    /// keeps our 1 Hz heartbeat going and records STATUSTEXTs.
    pub fn wait<T>(&mut self, secs: f64, pick: impl FnMut(&MavMessage) -> Option<T>) -> Option<T> {
        self.0.wait_opt(secs, pick)
    }

    /// Wait for a STATUSTEXT arriving from now on that contains one of
    /// `needles`; returns it.
    pub fn wait_text(&mut self, secs: f64, needles: &[&str]) -> Option<String> {
        let deadline = Instant::now() + Duration::from_secs_f64(secs);
        let mut seen = self.texts.len();
        while Instant::now() < deadline {
            self.wait(0.05, |m| {
                matches!(m, MavMessage::STATUSTEXT(_)).then_some(())
            });
            while seen < self.texts.len() {
                let t = &self.texts[seen];
                seen += 1;
                if needles.iter().any(|n| t.contains(n)) {
                    return Some(t.clone());
                }
            }
        }
        None
    }

    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        self.send(&command_long(command, p, (1, 1), 0));
        self.wait(5.0, |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
    }

    /// Upload `items` with the MISSION_ITEM_INT protocol and time it.
    pub fn upload(&mut self, items: &[MissionItem], secs: f64) -> Result<Upload, String> {
        let mission = MavMissionType::MAV_MISSION_TYPE_MISSION;
        let count = mission_count(items.len() as u16, (1, 1), mission, 0);
        let wire: Vec<_> = items
            .iter()
            .map(|it| item_to_int(it, 1, 1).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?;
        let t0 = Instant::now();
        self.send(&count);
        let mut last_item: Option<Instant> = None;
        let mut requests = 0usize;
        let deadline = t0 + Duration::from_secs_f64(secs);
        enum Got {
            Req(u16),
            Ack(MavMissionResult),
        }
        loop {
            let left = deadline
                .saturating_duration_since(Instant::now())
                .as_secs_f64();
            if left <= 0.0 {
                return Err(format!("no MISSION_ACK within {secs} s"));
            }
            let got = self.wait(left.min(1.0), |m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(Got::Req(r.seq)),
                MavMessage::MISSION_ACK(a) => Some(Got::Ack(a.mavtype)),
                _ => None,
            });
            match got {
                Some(Got::Req(s)) => {
                    let it = wire
                        .get(s as usize)
                        .ok_or(format!("item {s} requested of {}", items.len()))?;
                    requests += 1;
                    self.send(&MavMessage::MISSION_ITEM_INT(it.clone()));
                    if s as usize + 1 == items.len() {
                        last_item = Some(Instant::now());
                    }
                }
                Some(Got::Ack(result)) => {
                    let t_ack = Instant::now();
                    let t_last = last_item.unwrap_or(t_ack);
                    // A success's summary follows its ACK.
                    let summary = if result == MavMissionResult::MAV_MISSION_ACCEPTED {
                        self.wait_text(3.0, &["planned in"])
                    } else {
                        None
                    };
                    return Ok(Upload {
                        result,
                        protocol: t_last - t0,
                        plan_and_ack: t_ack - t_last,
                        total: t_ack - t0,
                        requests,
                        planned_ms: summary.as_deref().and_then(planned_ms),
                        summary,
                    });
                }
                None if requests == 0 => self.send(&count),
                None => {}
            }
        }
    }
}

/// One upload, timed at the ground station.
#[derive(Debug, Clone)]
pub struct Upload {
    pub result: MavMissionResult,
    /// MISSION_COUNT sent → last item sent.
    pub protocol: Duration,
    /// Last item sent → final MISSION_ACK received (validation, planning).
    pub plan_and_ack: Duration,
    pub total: Duration,
    /// Item requests answered (= items without loss).
    pub requests: usize,
    /// The service's own planning time, from its STATUSTEXT.
    pub planned_ms: Option<f64>,
    pub summary: Option<String>,
}

fn planned_ms(s: &str) -> Option<f64> {
    let i = s.find("planned in ")? + "planned in ".len();
    s[i..].split_whitespace().next()?.parse().ok()
}

pub fn text(b: &[u8]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    })
}

// ---- the timestamping relay -------------------------------------------

/// What the service sent for one FC state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// SET_ACTUATOR_CONTROL_TARGET group 0: the MPC's motor command.
    Motors,
    /// SET_ATTITUDE_TARGET with a setpoint (attitude mode).
    Attitude,
    /// SET_ATTITUDE_TARGET with every ignore bit: the on-ground tick.
    Tick,
}

/// Everything the relay saw, stamped on one monotonic clock.
#[derive(Debug, Default)]
pub struct RelayLog {
    /// ATTITUDE `time_boot_ms` and when it had been handed to the service.
    pub attitude: Vec<(u32, Instant)>,
    /// Step answers: stamp (ms of the state they answer), when they came.
    pub answers: Vec<(u32, Instant, Answer)>,
    pub datagrams_up: u64,
    pub datagrams_down: u64,
}

/// A UDP relay between the SITL (which sends to `sitl_side`) and the
/// service's FC port. The SITL → service thread stamps each ATTITUDE right
/// after forwarding it, the service → SITL thread stamps each datagram as
/// soon as it is received, before forwarding; frames are parsed only after
/// the stamp. The figure is thus the service's reaction plus two loopback
/// hops and the relay's own wake-up: an upper bound of "FC state received
/// → command sent".
pub struct Relay {
    pub sitl_side: SocketAddr,
    up_sock: Arc<UdpSocket>,
    sitl_peer: Arc<Mutex<Option<SocketAddr>>>,
    stop: Arc<AtomicBool>,
    pub log: Arc<Mutex<RelayLog>>,
    threads: Vec<JoinHandle<()>>,
}

impl Relay {
    pub fn start(serve_fc: SocketAddr) -> Result<Relay, String> {
        let io = |e: std::io::Error| e.to_string();
        let up = Arc::new(UdpSocket::bind("127.0.0.1:0").map_err(io)?);
        let down = Arc::new(UdpSocket::bind("127.0.0.1:0").map_err(io)?);
        down.connect(serve_fc).map_err(io)?;
        for s in [&up, &down] {
            s.set_read_timeout(Some(Duration::from_millis(50)))
                .map_err(io)?;
        }
        let sitl_side = up.local_addr().map_err(io)?;
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(RelayLog {
            attitude: Vec::with_capacity(64 * 1024),
            answers: Vec::with_capacity(64 * 1024),
            ..Default::default()
        }));
        let sitl_peer = Arc::new(Mutex::new(None));
        let mut threads = Vec::new();
        {
            let (up, down, stop, log, peer) = (
                up.clone(),
                down.clone(),
                stop.clone(),
                log.clone(),
                sitl_peer.clone(),
            );
            threads.push(std::thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, from)) = up.recv_from(&mut buf) else {
                        continue;
                    };
                    let _ = down.send(&buf[..n]);
                    let t = Instant::now();
                    {
                        let mut p = peer.lock().unwrap();
                        if *p != Some(from) {
                            *p = Some(from);
                        }
                    }
                    let att = parse_datagram(&buf[..n]).into_iter().find_map(|p| match p {
                        Parsed::Frame(f) => match f.msg {
                            Ok(MavMessage::ATTITUDE(a)) => Some(a.time_boot_ms),
                            _ => None,
                        },
                        _ => None,
                    });
                    let mut l = log.lock().unwrap();
                    l.datagrams_up += 1;
                    if let Some(ms) = att {
                        l.attitude.push((ms, t));
                    }
                }
            }));
        }
        {
            let (up, down, stop, log, peer) = (
                up.clone(),
                down.clone(),
                stop.clone(),
                log.clone(),
                sitl_peer.clone(),
            );
            threads.push(std::thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok(n) = down.recv(&mut buf) else {
                        continue;
                    };
                    let t = Instant::now();
                    let to = *peer.lock().unwrap();
                    if let Some(to) = to {
                        let _ = up.send_to(&buf[..n], to);
                    }
                    let mut answers = Vec::new();
                    for p in parse_datagram(&buf[..n]) {
                        let Parsed::Frame(f) = p else { continue };
                        match f.msg {
                            Ok(MavMessage::SET_ACTUATOR_CONTROL_TARGET(s)) if s.group_mlx == 0 => {
                                answers.push(((s.time_usec / 1000) as u32, Answer::Motors))
                            }
                            Ok(MavMessage::SET_ATTITUDE_TARGET(s)) => {
                                let tick = s.type_mask.bits() & (1 | 2 | 4 | 64 | 128) == 0xC7;
                                let kind = if tick { Answer::Tick } else { Answer::Attitude };
                                answers.push((s.time_boot_ms, kind));
                            }
                            _ => {}
                        }
                    }
                    let mut l = log.lock().unwrap();
                    l.datagrams_down += 1;
                    for (ms, kind) in answers {
                        l.answers.push((ms, t, kind));
                    }
                }
            }));
        }
        Ok(Relay {
            sitl_side,
            up_sock: up,
            sitl_peer,
            stop,
            log,
            threads,
        })
    }

    /// When the first motor command came, if one has.
    pub fn first_motors(&self) -> Option<Instant> {
        let l = self.log.lock().unwrap();
        l.answers
            .iter()
            .find(|(_, _, k)| *k == Answer::Motors)
            .map(|(_, t, _)| *t)
    }

    /// Ask the SITL to exit cleanly (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    /// p1 = 2), straight from the relay's socket.
    pub fn shutdown_sitl(&self) {
        let Some(to) = *self.sitl_peer.lock().unwrap() else {
            return;
        };
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 2.0,
            command: MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let _ = self.up_sock.send_to(&encode_v2(h, &msg), to);
    }

    /// Send the SITL a HEARTBEAT every `period` from a thread of its own
    /// (see `benches/serve.rs`: works around the SITL's jiffy-granular
    /// real-time pacing by waking it, as GCS traffic does in the flood).
    pub fn wake_sitl(&mut self, period: Duration) {
        let (sock, peer, stop) = (
            self.up_sock.clone(),
            self.sitl_peer.clone(),
            self.stop.clone(),
        );
        self.threads.push(std::thread::spawn(move || {
            let h = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            };
            let frame = encode_v2(h, &gcs_heartbeat());
            while !stop.load(Ordering::Relaxed) {
                if let Some(to) = *peer.lock().unwrap() {
                    let _ = sock.send_to(&frame, to);
                }
                // thread::sleep is an hrtimer (≈ 30 µs late here), unlike
                // a socket read timeout.
                std::thread::sleep(period);
            }
        }));
    }

    pub fn stop(mut self) -> RelayLog {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        std::mem::take(&mut *self.log.lock().unwrap())
    }
}

// ---- latency statistics ------------------------------------------------

/// Control-cycle figures over one window.
#[derive(Debug, Clone, Default)]
pub struct CycleStats {
    /// ATTITUDEs forwarded to the service in the window.
    pub states: usize,
    /// Of those, answered with motor commands (flying, MPC).
    pub motor_cycles: usize,
    /// Answered with a tick or attitude setpoint instead.
    pub other_answers: usize,
    /// No answer within 4 ms (one 250 Hz period) of the state.
    pub missed: usize,
    /// Answered, but only after the next ATTITUDE had been forwarded
    /// (counts the SITL's own bunching when it catches up on real time).
    pub after_next_state: usize,
    /// Gaps between consecutive ATTITUDEs at the relay, µs, sorted.
    pub gap_us: Vec<f64>,
    /// `time_boot_ms` of the states in the window.
    pub stamps: Vec<u32>,
    /// Never answered at all.
    pub unanswered: usize,
    /// Motor-command latencies, µs, sorted.
    pub latency_us: Vec<f64>,
    pub window_s: f64,
}

impl CycleStats {
    /// States stamped in [from, from + window) against their answers.
    pub fn compute(log: &RelayLog, from: Instant, window: Duration) -> CycleStats {
        let mut first: HashMap<u32, (Instant, Answer)> = HashMap::new();
        for &(ms, t, k) in &log.answers {
            first.entry(ms).or_insert((t, k));
        }
        let mut s = CycleStats {
            window_s: window.as_secs_f64(),
            ..Default::default()
        };
        let end = from + window;
        let limit = Duration::from_millis(4);
        for (i, &(ms, t)) in log.attitude.iter().enumerate() {
            if t < from || t >= end {
                continue;
            }
            s.states += 1;
            s.stamps.push(ms);
            let next = log.attitude.get(i + 1).map(|&(_, t)| t);
            if let Some(n) = next {
                s.gap_us
                    .push(n.saturating_duration_since(t).as_secs_f64() * 1e6);
            }
            match first.get(&ms) {
                None => {
                    s.unanswered += 1;
                    s.missed += 1;
                }
                Some(&(ta, kind)) => {
                    let lat = ta.saturating_duration_since(t);
                    if lat > limit {
                        s.missed += 1;
                    }
                    if next.is_some_and(|n| ta > n) {
                        s.after_next_state += 1;
                    }
                    match kind {
                        Answer::Motors => {
                            s.motor_cycles += 1;
                            s.latency_us.push(lat.as_secs_f64() * 1e6);
                        }
                        _ => s.other_answers += 1,
                    }
                }
            }
        }
        s.latency_us.sort_by(f64::total_cmp);
        s.gap_us.sort_by(f64::total_cmp);
        s
    }

    pub fn percentile(&self, p: f64) -> f64 {
        percentile(&self.latency_us, p)
    }

    pub fn max(&self) -> f64 {
        self.latency_us.last().copied().unwrap_or(f64::NAN)
    }

    /// Motor answers slower than `us`.
    pub fn over(&self, us: f64) -> usize {
        self.latency_us.iter().filter(|&&l| l > us).count()
    }
}

/// The service's own reaction time from its `--tlog` (each frame stamped
/// by the hub as it is received, and as it is handed to the link task to
/// send): first record of each ATTITUDE `time_boot_ms` in `stamps` (the
/// later copies are the GCS telemetry stream) → the first
/// SET_ACTUATOR_CONTROL_TARGET group 0 answering it. µs, sorted.
pub fn tlog_cycle_latencies(path: &Path, stamps: &[u32]) -> Result<Vec<f64>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let records = morphlink::link::tlog::read_tlog(&bytes).map_err(|e| e.to_string())?;
    let wanted: std::collections::HashSet<u32> = stamps.iter().copied().collect();
    let mut state: HashMap<u32, u64> = HashMap::new();
    let mut answer: HashMap<u32, u64> = HashMap::new();
    for r in &records {
        for p in parse_datagram(&r.frame) {
            let Parsed::Frame(f) = p else { continue };
            match f.msg {
                Ok(MavMessage::ATTITUDE(a)) if wanted.contains(&a.time_boot_ms) => {
                    state.entry(a.time_boot_ms).or_insert(r.time_us);
                }
                Ok(MavMessage::SET_ACTUATOR_CONTROL_TARGET(c)) if c.group_mlx == 0 => {
                    answer
                        .entry((c.time_usec / 1000) as u32)
                        .or_insert(r.time_us);
                }
                _ => {}
            }
        }
    }
    let mut out: Vec<f64> = state
        .iter()
        .filter_map(|(ms, t)| answer.get(ms).map(|a| a.saturating_sub(*t) as f64))
        .collect();
    out.sort_by(f64::total_cmp);
    Ok(out)
}

/// The `p`-th percentile of sorted values (nearest rank), NaN if empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

// ---- the GCS flood ------------------------------------------------------

/// A second ground station sending `rate` messages/s to the service:
/// HEARTBEAT, PARAM_REQUEST_READ (each answered with a PARAM_VALUE) and
/// random telemetry (VFR_HUD, GPS_RAW_INT, SYSTEM_TIME; not consumed by the
/// service, so routed on to the FC), one third each, one frame a datagram.
pub struct Flood {
    stop: Arc<AtomicBool>,
    pub stats: Arc<FloodStats>,
    threads: Vec<JoinHandle<()>>,
    started: Instant,
}

#[derive(Debug, Default)]
pub struct FloodStats {
    pub sent: AtomicU64,
    pub received: AtomicU64,
    pub param_values: AtomicU64,
}

const PARAM_NAMES: [&str; 16] = [
    "PLN_MU_R",
    "PLN_MU_L",
    "PLN_DEGREE",
    "MPC_MODE",
    "MPC_NY",
    "MPC_NU",
    "MPC_POS_HZ",
    "MPC_ATT_HZ",
    "TEL_RATE_HZ",
    "FS_FC_TIMEOUT",
    "FS_GCS_TIMEOUT",
    "FS_GCS_ACT",
    "FS_TRACK_ERR",
    "TKO_ALT",
    "TKO_SPEED",
    "LND_SPEED",
];

/// SplitMix64: enough randomness for message contents, no dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next() >> 40) as f32 / (1u64 << 24) as f32)
    }
}

fn flood_message(i: u64, rng: &mut Rng) -> MavMessage {
    match i % 3 {
        0 => gcs_heartbeat(),
        1 => {
            let name = PARAM_NAMES[(rng.next() % PARAM_NAMES.len() as u64) as usize];
            let mut id = [0u8; 16];
            id[..name.len()].copy_from_slice(name.as_bytes());
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
            })
        }
        _ => match rng.next() % 3 {
            0 => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: rng.f32(0.0, 20.0),
                groundspeed: rng.f32(0.0, 20.0),
                alt: rng.f32(400.0, 600.0),
                climb: rng.f32(-5.0, 5.0),
                heading: (rng.next() % 360) as i16,
                throttle: (rng.next() % 101) as u16,
            }),
            1 => MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: rng.next() >> 20,
                lat: 473_977_420 + (rng.next() % 1000) as i32,
                lon: 85_455_940 + (rng.next() % 1000) as i32,
                alt: 488_000 + (rng.next() % 1000) as i32,
                eph: 100,
                epv: 100,
                vel: (rng.next() % 2000) as u16,
                cog: (rng.next() % 36000) as u16,
                fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                satellites_visible: 12,
                ..Default::default()
            }),
            _ => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: rng.next() >> 12,
                time_boot_ms: (rng.next() >> 40) as u32,
            }),
        },
    }
}

impl Flood {
    pub fn start(to: SocketAddr, rate: f64, seed: u64) -> Result<Flood, String> {
        let io = |e: std::io::Error| e.to_string();
        let sock = UdpSocket::bind("127.0.0.1:0").map_err(io)?;
        sock.connect(to).map_err(io)?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(io)?;
        let rx = sock.try_clone().map_err(io)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(FloodStats::default());
        let started = Instant::now();
        let mut threads = Vec::new();
        {
            let (stop, stats) = (stop.clone(), stats.clone());
            threads.push(std::thread::spawn(move || {
                let mut rng = Rng(seed);
                let mut i = 0u64;
                let mut seq = 0u8;
                while !stop.load(Ordering::Relaxed) {
                    // Paced on the elapsed time: a late wake-up sends the
                    // deficit, so the mean rate holds under load.
                    let due = (started.elapsed().as_secs_f64() * rate) as u64;
                    while i < due {
                        let h = MavHeader {
                            system_id: 254,
                            component_id: 190,
                            sequence: seq,
                        };
                        seq = seq.wrapping_add(1);
                        let _ = sock.send(&encode_v2(h, &flood_message(i, &mut rng)));
                        i += 1;
                    }
                    stats.sent.store(i, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_micros(500));
                }
            }));
        }
        {
            let (stop, stats) = (stop.clone(), stats.clone());
            threads.push(std::thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok(n) = rx.recv(&mut buf) else { continue };
                    for p in parse_datagram(&buf[..n]) {
                        if let Parsed::Frame(f) = p {
                            stats.received.fetch_add(1, Ordering::Relaxed);
                            if matches!(f.msg, Ok(MavMessage::PARAM_VALUE(_))) {
                                stats.param_values.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                }
            }));
        }
        Ok(Flood {
            stop,
            stats,
            threads,
            started,
        })
    }

    /// Stop; returns (sent, PARAM_VALUEs back, seconds flooded).
    pub fn stop(mut self) -> (u64, u64, f64) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        (
            self.stats.sent.load(Ordering::Relaxed),
            self.stats.param_values.load(Ordering::Relaxed),
            self.started.elapsed().as_secs_f64(),
        )
    }
}

// ---- missions -------------------------------------------------------------

fn item(seq: usize, frame: u8, command: u16, params: [f64; 4], xyz: [f64; 3]) -> MissionItem {
    MissionItem {
        seq: seq as u16,
        frame,
        command,
        current: seq == 0,
        autocontinue: true,
        params,
        x: xyz[0],
        y: xyz[1],
        z: xyz[2],
    }
}

/// A long zig-zag mission of exactly `n` items (n ≥ 8), written in local
/// NED and shipped global (MAV_FRAME_GLOBAL_RELATIVE_ALT about home, as
/// every file in `mission/`): home,
/// take-off to 3 m, then legs of 2–4.5 m, each with a fixed 2.5 s
/// duration (MAV_CMD_USER_2) and, on every fifth leg, a corridor
/// (MAV_CMD_USER_1: δ 0.15 m, D 0.20 m — the paper's, so the arm must
/// shrink there), and a final NAV_LAND. Any spare slot (when `n` does not
/// fall on a leg boundary) is a DO_CHANGE_SPEED of 4.5 m/s (the paper
/// vehicle's top speed) after the take-off, above any speed these legs need.
pub fn zigzag_mission(n: usize) -> Vec<MissionItem> {
    assert!(n >= 8, "a zig-zag mission needs at least 8 items");
    let home = GeoPoint::DEFAULT_HOME;
    let mut legs: Vec<Vec<MissionItem>> = Vec::new();
    let mut used = 3; // home, take-off, land
    let mut k = 0usize;
    loop {
        let corridor = k % 5 == 2;
        let need = 2 + corridor as usize;
        if used + need > n {
            break;
        }
        let kf = k as f64;
        let to = [
            3.0 * kf.cos() + 0.5 * kf,
            2.5 * (1.3 * kf).sin(),
            -3.0 - (0.7 * kf).sin(),
        ];
        let mut leg = vec![item(
            0,
            frame::MISSION,
            cmd::LEG_DURATION,
            [2.5, 0.0, 0.0, 0.0],
            [0.0; 3],
        )];
        if corridor {
            leg.push(item(
                0,
                frame::MISSION,
                cmd::CORRIDOR,
                [0.15, 0.20, 0.0, 0.0],
                [0.0; 3],
            ));
        }
        leg.push(item(
            0,
            frame::LOCAL_NED,
            cmd::NAV_WAYPOINT,
            [0.0, 0.0, 0.0, f64::NAN],
            to,
        ));
        used += need;
        legs.push(leg);
        k += 1;
    }
    let mut items = vec![
        item(
            0,
            frame::GLOBAL,
            cmd::NAV_WAYPOINT,
            [0.0; 4],
            [home.lat, home.lon, home.alt],
        ),
        item(
            0,
            frame::LOCAL_NED,
            cmd::NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f64::NAN],
            [0.0, 0.0, -3.0],
        ),
    ];
    for _ in used..n {
        items.push(item(
            0,
            frame::MISSION,
            cmd::DO_CHANGE_SPEED,
            [1.0, 4.5, -1.0, 0.0],
            [0.0; 3],
        ));
    }
    items.extend(legs.into_iter().flatten());
    // Land below the last waypoint (a landing point of its own would be
    // one more leg, automatically timed).
    let last = items[items.len() - 1];
    items.push(item(
        0,
        frame::LOCAL_NED,
        cmd::NAV_LAND,
        [0.0, 0.0, 0.0, f64::NAN],
        [last.x, last.y, 0.0],
    ));
    for (i, it) in items.iter_mut().enumerate() {
        it.seq = i as u16;
        it.current = i == 0;
    }
    morphlink::mission::to_global(&items, home)
}

/// The paper mission of `mission/paper_corridor.plan` without its final
/// NAV_LAND, so it ends hovering and can be started again in the air.
pub fn paper_mission_hovering() -> Result<Vec<MissionItem>, String> {
    let path = repo().join("mission/paper_corridor.plan");
    let mut items = morphlink::mission::load_mission_file(&path).map_err(|e| e.to_string())?;
    if items.last().is_some_and(|i| i.command == cmd::NAV_LAND) {
        items.pop();
    }
    Ok(items)
}
