//! The SITL's main loop: plant + flight controller + MAVLink link, paced by
//! the wall clock (`speed` × real time) or in lockstep with the client.
//! See `sim/README.md` for the messages and the lockstep protocol.

use crate::fc::{FcConfig, FlightController, FlightMode};
use crate::link::{Endpoint, Link, LinkCounters};
use crate::plant::{ActuatorCommand, Plant, PlantError, PlantState};
use crate::PlantConfig;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MessageData};
use morphlink_vehicle::Vehicle;
use morphlink_wire::frame::{Parsed, Unparsed};
use morphlink_wire::payload::{CommandAckView, CommandView};
use morphlink_wire::text::{name10, status_chunk};
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Truth-log columns (INTERFACES.md §2 names first).
pub const TRUTH_HEADER: &str =
    "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,arm,arm_rate,w1,w2,w3,w4,disturbance";

/// The vehicle's home: local NED origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Home {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl Default for Home {
    /// PX4 SITL's default home.
    fn default() -> Self {
        Self {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        }
    }
}

/// Telemetry rates, Hz (each is rounded to a whole number of physics steps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    pub attitude: f64,
    pub position: f64,
    pub imu: f64,
    pub actuator: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Self {
            attitude: 250.0,
            position: 50.0,
            imu: 250.0,
            actuator: 50.0,
        }
    }
}

/// Everything the SITL is started with.
#[derive(Debug, Clone)]
pub struct SitlOptions {
    pub fc: Endpoint,
    pub vehicle: Vehicle,
    pub plant: PlantConfig,
    pub fc_config: FcConfig,
    pub home: Home,
    pub lockstep: bool,
    /// Wall-clock pacing: simulated seconds per wall second (ignored in lockstep).
    pub speed: f64,
    pub loss: f64,
    /// Added to every incoming message before the FC sees it, s (simulated).
    pub latency: f64,
    pub seed: u64,
    pub truth_log: Option<PathBuf>,
    pub rates: Rates,
    /// FC control rate, Hz.
    pub control_rate: f64,
    /// Stop after this much simulated time, s.
    pub duration: Option<f64>,
    /// Lockstep: re-send the state after this long without the step's setpoint.
    pub lockstep_resend: Duration,
    pub system_id: u8,
    pub component_id: u8,
    /// Start from this state instead of at rest on the ground (the FC still
    /// starts disarmed).
    pub initial_state: Option<PlantState>,
    /// Fault injection: the link goes silent for a while (none by default).
    pub stall: Option<Stall>,
}

/// A stall of the FC's telemetry: from `at` s (simulated) after the FC is
/// first armed (so a mission flown in lockstep meets it at the same point
/// however long its upload took), for `duration` s, nothing is sent (state, heartbeat, STATUSTEXT: those wait), while the
/// plant and the FC fly on. Lockstep cannot wait for a client that hears
/// nothing, so a stall is flown at real-time pace, as a real one would be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stall {
    pub at: f64,
    pub duration: f64,
}

impl Stall {
    /// `T:D` (seconds).
    pub fn parse(s: &str) -> Result<Stall, String> {
        let bad = || format!("stall `{s}`: expected T:D, seconds, T ≥ 0, D > 0");
        let (t, d) = s.split_once(':').ok_or_else(bad)?;
        let (at, duration) = (
            t.trim().parse().map_err(|_| bad())?,
            d.trim().parse().map_err(|_| bad())?,
        );
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(at) && ok(duration) && duration > 0.0) {
            return Err(bad());
        }
        Ok(Stall { at, duration })
    }

    fn covers(&self, t: f64) -> bool {
        t >= self.at && t < self.at + self.duration
    }
}

impl SitlOptions {
    pub fn new(fc: Endpoint, vehicle: Vehicle) -> Self {
        Self {
            fc,
            vehicle,
            plant: PlantConfig::default(),
            fc_config: FcConfig::default(),
            home: Home::default(),
            lockstep: false,
            speed: 1.0,
            loss: 0.0,
            latency: 0.0,
            seed: 0,
            truth_log: None,
            rates: Rates::default(),
            control_rate: 250.0,
            duration: None,
            lockstep_resend: Duration::from_millis(10),
            system_id: 1,
            component_id: 1,
            initial_state: None,
            stall: None,
        }
    }
}

/// Why the SITL could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("option `{option}` = {value} is invalid: {why}")]
    Option {
        option: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("cannot open the link: {0}")]
    Link(io::Error),
    #[error("cannot write the truth log {path}: {source}")]
    TruthLog { path: String, source: io::Error },
    #[error("link failed: {0}")]
    Io(#[from] io::Error),
}

/// Counts the SITL reports at the end (and the bad-message total as
/// NAMED_VALUE_INT `BAD_MSGS` at 1 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Summary {
    pub sim_time: f64,
    pub steps: u64,
    pub wall_time: f64,
    /// Everything below that was not a usable message, in total.
    pub bad_msgs: u64,
    pub garbage: u64,
    pub truncated: u64,
    pub bad_crc: u64,
    pub unknown_ids: u64,
    pub unparsable: u64,
    pub invalid_setpoints: u64,
    pub unsupported_setpoints: u64,
    /// Lockstep: setpoints for a step already taken (client repeats).
    pub stale_setpoints: u64,
    /// Lockstep: times the state was sent again for want of a setpoint.
    pub resends: u64,
    pub link: LinkCounters,
    pub armed_at_end: bool,
    pub failsafe: bool,
    /// Touch-downs of the plant (take-off pads and landings included).
    pub touchdowns: u64,
    /// The crash, if a touch-down was beyond the plant's crash limits.
    pub crash: Option<crate::plant::Touchdown>,
}

#[derive(Debug, Default, Clone, Copy)]
struct BadCounts {
    garbage: u64,
    truncated: u64,
    bad_crc: u64,
    unknown_ids: u64,
    unparsable: u64,
}

impl BadCounts {
    fn total(&self) -> u64 {
        self.garbage + self.truncated + self.bad_crc + self.unknown_ids + self.unparsable
    }
}

fn period_steps(rate: f64, dt: f64, option: &'static str) -> Result<u64, SitlError> {
    if !(rate.is_finite() && rate > 0.0 && rate <= 1.0 / dt + 1e-9) {
        return Err(SitlError::Option {
            option,
            value: rate,
            why: "must be > 0 and at most the physics rate",
        });
    }
    Ok(((1.0 / (rate * dt)).round() as u64).max(1))
}

struct TruthLog {
    out: BufWriter<File>,
    path: String,
}

impl TruthLog {
    fn row(&mut self, s: &PlantState, disturbance: f64) -> Result<(), SitlError> {
        let (roll, pitch, yaw) = s.euler();
        let w = s.motor_speed;
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.t,
            s.pos.x,
            s.pos.y,
            s.pos.z,
            s.vel.x,
            s.vel.y,
            s.vel.z,
            roll,
            pitch,
            yaw,
            s.body_rate.x,
            s.body_rate.y,
            s.body_rate.z,
            s.arm,
            s.arm_rate,
            w[0],
            w[1],
            w[2],
            w[3],
            disturbance
        )
        .map_err(|source| SitlError::TruthLog {
            path: self.path.clone(),
            source,
        })
    }
}

struct Pending {
    at: f64,
    header: MavHeader,
    msg: MavMessage,
}

/// The running SITL.
pub struct Sitl {
    opts: SitlOptions,
    plant: Plant,
    fc: FlightController,
    link: Link,
    log: Option<TruthLog>,
    pending: VecDeque<Pending>,
    bad: BadCounts,
    stale: u64,
    resends: u64,
    shutdown: bool,
    failed_reported: [bool; 4],
    prev_vel: Vector3<f64>,
    cmd: ActuatorCommand,
    div: Divisors,
    started: Instant,
    /// Wall time the current stall began; simulated time of the first arming.
    stall_wall: Option<Instant>,
    armed_at: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Divisors {
    control: u64,
    attitude: u64,
    position: u64,
    imu: u64,
    actuator: u64,
    heartbeat: u64,
}

impl Sitl {
    /// Build the plant, open the link and the truth log.
    pub fn new(mut opts: SitlOptions) -> Result<Self, SitlError> {
        let dt = opts.plant.dt;
        opts.plant.seed = opts.seed;
        let div = Divisors {
            control: period_steps(opts.control_rate, dt, "control rate")?,
            attitude: period_steps(opts.rates.attitude, dt, "attitude rate")?,
            position: period_steps(opts.rates.position, dt, "position rate")?,
            imu: period_steps(opts.rates.imu, dt, "imu rate")?,
            actuator: period_steps(opts.rates.actuator, dt, "actuator rate")?,
            heartbeat: period_steps(1.0, dt, "heartbeat rate")?,
        };
        let check = |option, value: f64, ok: bool, why| {
            if ok {
                Ok(())
            } else {
                Err(SitlError::Option { option, value, why })
            }
        };
        check(
            "loss",
            opts.loss,
            (0.0..1.0).contains(&opts.loss),
            "must be in [0, 1)",
        )?;
        check(
            "latency",
            opts.latency,
            opts.latency.is_finite() && opts.latency >= 0.0,
            "must be ≥ 0",
        )?;
        check(
            "speed",
            opts.speed,
            opts.speed.is_finite() && opts.speed > 0.0,
            "must be > 0",
        )?;
        check(
            "offboard timeout",
            opts.fc_config.offboard_timeout,
            opts.fc_config.offboard_timeout.is_finite() && opts.fc_config.offboard_timeout > 0.0,
            "must be > 0",
        )?;
        if let Some(d) = opts.duration {
            check("duration", d, d.is_finite() && d > 0.0, "must be > 0")?;
        }
        let plant = match opts.initial_state {
            None => Plant::try_new(opts.vehicle.clone(), opts.plant.clone())?,
            Some(s) => Plant::try_with_state(opts.vehicle.clone(), opts.plant.clone(), s)?,
        };
        let link = Link::open(
            &opts.fc,
            opts.system_id,
            opts.component_id,
            opts.loss,
            opts.seed,
        )
        .map_err(SitlError::Link)?;
        let log = match &opts.truth_log {
            None => None,
            Some(p) => {
                let path = p.display().to_string();
                let file = File::create(p).map_err(|source| SitlError::TruthLog {
                    path: path.clone(),
                    source,
                })?;
                let mut out = BufWriter::new(file);
                writeln!(out, "{TRUTH_HEADER}").map_err(|source| SitlError::TruthLog {
                    path: path.clone(),
                    source,
                })?;
                Some(TruthLog { out, path })
            }
        };
        let fc = FlightController::new(&opts.vehicle, opts.fc_config);
        let cmd = ActuatorCommand::stopped(&opts.vehicle, opts.vehicle.arm.nominal);
        Ok(Self {
            plant,
            fc,
            link,
            log,
            pending: VecDeque::new(),
            bad: BadCounts::default(),
            stale: 0,
            resends: 0,
            shutdown: false,
            failed_reported: [false; 4],
            prev_vel: Vector3::zeros(),
            cmd,
            div,
            started: Instant::now(),
            stall_wall: None,
            armed_at: None,
            opts,
        })
    }

    /// The socket's own address (for tests that start the SITL in-process).
    pub fn local_addr(&self) -> io::Result<std::net::SocketAddr> {
        self.link.local_addr()
    }

    /// Run until `duration`, a shutdown command, or `stop` is set.
    pub fn run(mut self, stop: &AtomicBool) -> Result<Summary, SitlError> {
        self.started = Instant::now();
        let dt = self.opts.plant.dt;
        if let Some(log) = &mut self.log {
            log.row(self.plant.state(), 0.0)?;
        }
        let end_steps = self.opts.duration.map(|d| (d / dt).round() as u64);
        loop {
            if stop.load(Ordering::Relaxed) || self.shutdown {
                break;
            }
            let i = self.plant.steps();
            if end_steps.is_some_and(|e| i >= e) {
                break;
            }
            let t = self.plant.time();
            let stall_deadline = self.stall_pacing(t);
            let stalled = stall_deadline.is_some();
            let bundle = match stalled {
                true => Vec::new(),
                false => self.telemetry(i),
            };
            for m in &bundle {
                self.link.send(m);
            }
            let attitude_due = i % self.div.attitude == 0;
            if let (true, Some(deadline)) = (self.opts.lockstep, stall_deadline) {
                self.poll_until(deadline, t)?;
            } else if self.opts.lockstep {
                if attitude_due {
                    self.wait_for_step(t, &bundle, stop)?;
                    if self.shutdown || stop.load(Ordering::Relaxed) {
                        break;
                    }
                } else {
                    self.poll(Duration::ZERO, t)?;
                }
            } else {
                let deadline = self.started + Duration::from_secs_f64(t / self.opts.speed);
                self.poll_until(deadline, t)?;
            }
            self.deliver(t);
            if i % self.div.control == 0 {
                let seen = self.plant.measured();
                self.cmd = self.fc.output(&seen, t, self.div.control as f64 * dt);
                if !stalled {
                    self.statustexts();
                }
            }
            self.prev_vel = self.plant.state().vel;
            let crashed = self.plant.crash().is_some();
            self.plant.step(&self.cmd);
            if let (false, Some(c)) = (crashed, self.plant.crash()) {
                self.fc.report_crash(&c);
            }
            if let Some(log) = &mut self.log {
                log.row(self.plant.state(), self.plant.disturbance_offset().norm())?;
            }
            if self.plant.steps() % 1000 == 0 {
                if let Some(log) = &mut self.log {
                    let _ = log.out.flush();
                }
            }
        }
        if let Some(log) = &mut self.log {
            log.out.flush().map_err(|source| SitlError::TruthLog {
                path: log.path.clone(),
                source,
            })?;
        }
        Ok(self.summary())
    }

    /// During a stall, the wall-clock deadline of the step at `t` (real-time
    /// pace from the stall's start); `None` outside one.
    fn stall_pacing(&mut self, t: f64) -> Option<Instant> {
        if self.fc.armed() && self.armed_at.is_none() {
            self.armed_at = Some(t);
        }
        let since_arming = t - self.armed_at.unwrap_or(f64::INFINITY);
        let stall = self.opts.stall.filter(|s| s.covers(since_arming));
        let Some(s) = stall else {
            if self.stall_wall.take().is_some() {
                tracing::warn!("stall over at {t:.3} s: sending again");
            }
            return None;
        };
        let start = *self.stall_wall.get_or_insert_with(|| {
            tracing::warn!("stall at {t:.3} s for {} s: sending nothing", s.duration);
            Instant::now()
        });
        Some(start + Duration::from_secs_f64(since_arming - s.at))
    }

    fn summary(&self) -> Summary {
        let r = self.fc.refusals();
        Summary {
            sim_time: self.plant.time(),
            steps: self.plant.steps(),
            wall_time: self.started.elapsed().as_secs_f64(),
            bad_msgs: self.bad_total(),
            garbage: self.bad.garbage,
            truncated: self.bad.truncated,
            bad_crc: self.bad.bad_crc,
            unknown_ids: self.bad.unknown_ids,
            unparsable: self.bad.unparsable,
            invalid_setpoints: r.invalid_setpoints,
            unsupported_setpoints: r.unsupported_setpoints,
            stale_setpoints: self.stale,
            resends: self.resends,
            link: self.link.counters(),
            armed_at_end: self.fc.armed(),
            failsafe: self.fc.mode() == FlightMode::Failsafe,
            touchdowns: self.plant.touchdowns(),
            crash: self.plant.crash(),
        }
    }

    fn bad_total(&self) -> u64 {
        let r = self.fc.refusals();
        self.bad.total() + r.invalid_setpoints + r.unsupported_setpoints
    }

    /// Lockstep: wait for the setpoint of the step at `t`, re-sending the
    /// state when it does not come.
    fn wait_for_step(
        &mut self,
        t: f64,
        bundle: &[MavMessage],
        stop: &AtomicBool,
    ) -> Result<(), SitlError> {
        let t_ms = (t * 1000.0).round() as u64;
        let mut last_send = Instant::now();
        loop {
            if stop.load(Ordering::Relaxed) || self.shutdown {
                return Ok(());
            }
            let wait = self
                .opts
                .lockstep_resend
                .saturating_sub(last_send.elapsed());
            if wait.is_zero() {
                self.resends += 1;
                for m in bundle {
                    self.link.send(m);
                }
                last_send = Instant::now();
                continue;
            }
            if let Some(d) = self.link.recv(wait)? {
                if self.frames(d, t, Some(t_ms)) {
                    return Ok(());
                }
            }
        }
    }

    /// Real time: take what arrives until `deadline`.
    fn poll_until(&mut self, deadline: Instant, t: f64) -> Result<(), SitlError> {
        // Socket read timeouts are rounded up to the kernel tick (a 1–3 ms
        // timeout returns after 8 ms on this kernel), too coarse for a 4 ms
        // state period: block on the socket only while the deadline is far
        // off, then drain without blocking and sleep (high-resolution
        // timer) in short slices.
        const COARSE: Duration = Duration::from_millis(10);
        const SLICE: Duration = Duration::from_micros(200);
        loop {
            let now = Instant::now();
            if now >= deadline {
                return self.poll(Duration::ZERO, t);
            }
            let left = deadline - now;
            if left > COARSE {
                if let Some(d) = self.link.recv(left - COARSE)? {
                    self.frames(d, t, None);
                }
                continue;
            }
            while let Some(d) = self.link.recv(Duration::ZERO)? {
                self.frames(d, t, None);
            }
            std::thread::sleep(SLICE.min(left));
        }
    }

    /// Take every datagram already waiting.
    fn poll(&mut self, timeout: Duration, t: f64) -> Result<(), SitlError> {
        while let Some(d) = self.link.recv(timeout)? {
            self.frames(d, t, None);
        }
        Ok(())
    }

    /// Queue the messages of what one read brought (a datagram, or the
    /// frames a serial read completed). Returns whether it carried the
    /// setpoint of lockstep step `step_ms`.
    fn frames(&mut self, items: Vec<Parsed>, t: f64, step_ms: Option<u64>) -> bool {
        let mut stepped = false;
        for item in items {
            let frame = match item {
                Parsed::Frame(f) => f,
                Parsed::Garbage {
                    crc_failure,
                    truncated,
                    ..
                } => {
                    match (crc_failure, truncated) {
                        (true, _) => self.bad.bad_crc += 1,
                        (false, true) => self.bad.truncated += 1,
                        (false, false) => self.bad.garbage += 1,
                    }
                    self.warn_bad();
                    continue;
                }
            };
            let (header, msg) = match frame.msg {
                Ok(msg) => (frame.header, msg),
                Err(raw) => {
                    if raw.reason == Unparsed::UnknownId {
                        self.bad.unknown_ids += 1;
                    } else {
                        self.bad.unparsable += 1;
                        if raw.msg_id == COMMAND_LONG_DATA::ID {
                            self.unsupported_command_ack(raw.header, &raw.payload);
                        }
                    }
                    self.warn_bad();
                    continue;
                }
            };
            if let Some(target) = target_of(&msg) {
                if target != 0 && target != self.opts.system_id {
                    continue;
                }
            }
            if self.opts.lockstep {
                if let Some(stamp) = FlightController::step_stamp_ms(&msg) {
                    let now_ms = (t * 1000.0).round() as u64;
                    if stamp < now_ms {
                        // A repeat for a step already taken.
                        self.stale += 1;
                        continue;
                    }
                    if step_ms.is_some() && valid_setpoint_shape(&msg) {
                        stepped = true;
                    }
                }
            }
            self.pending.push_back(Pending {
                at: t + self.opts.latency,
                header,
                msg,
            });
        }
        stepped
    }

    fn warn_bad(&self) {
        let total = self.bad_total();
        if total == 1 || total.is_power_of_two() {
            tracing::warn!("{total} bad messages so far (ignored)");
        }
    }

    /// A COMMAND_LONG whose MAV_CMD the dialect does not know still gets
    /// its COMMAND_ACK (UNSUPPORTED), built from the raw payload.
    fn unsupported_command_ack(&mut self, from: MavHeader, payload: &[u8]) {
        let Some(cmd) = CommandView::from_payload(COMMAND_LONG_DATA::ID, payload) else {
            return;
        };
        let ack = CommandAckView {
            command: cmd.command,
            result: MavResult::MAV_RESULT_UNSUPPORTED as u8,
            target_system: from.system_id as u8,
            target_component: from.component_id,
        };
        let header = self.link.next_header();
        self.link.send_frame(&ack.frame(header));
    }

    /// Hand the FC every queued message whose latency has passed.
    fn deliver(&mut self, t: f64) {
        while let Some(p) = self.pending.front() {
            if p.at > t + 1e-9 {
                break;
            }
            let p = self.pending.pop_front().expect("front exists");
            let h = self
                .fc
                .handle(t, p.header.system_id as u8, p.header.component_id, &p.msg);
            for r in &h.replies {
                self.link.send(r);
            }
            if h.shutdown {
                tracing::info!("shutdown commanded");
                self.shutdown = true;
            }
        }
    }

    fn statustexts(&mut self) {
        let failed = self.plant.failed_motors();
        for (i, f) in failed.iter().enumerate() {
            if *f && !self.failed_reported[i] {
                self.failed_reported[i] = true;
                let text = format!("Motor {} failed", i + 1);
                tracing::warn!("{text}");
                self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text);
            }
        }
        for e in self.fc.take_events() {
            let sev = if e.warning {
                MavSeverity::MAV_SEVERITY_WARNING
            } else {
                MavSeverity::MAV_SEVERITY_INFO
            };
            self.statustext(sev, &e.text);
        }
    }

    /// One STATUSTEXT, cut at 50 bytes: the service forwards each FC text
    /// as one of its own, so the FC does not chunk.
    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        self.link
            .send(&status_chunk(severity, text.as_bytes(), 0, 0));
    }

    /// The messages due at physics step `i`, ATTITUDE (the lockstep marker)
    /// last.
    fn telemetry(&mut self, i: u64) -> Vec<MavMessage> {
        let dt = self.opts.plant.dt;
        let s = self.plant.measured();
        let truth = *self.plant.state();
        let t_ms = (s.t * 1000.0).round() as u32;
        let t_us = (s.t * 1e6).round() as u64;
        let d = self.div;
        let mut out = Vec::new();
        if i % d.heartbeat == 0 {
            out.push(self.heartbeat());
            out.push(MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                time_boot_ms: t_ms,
                value: self.bad_total().min(i32::MAX as u64) as i32,
                name: name10("BAD_MSGS"),
            }));
        }
        if i % d.position == 0 {
            out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: s.pos.x as f32,
                y: s.pos.y as f32,
                z: s.pos.z as f32,
                vx: s.vel.x as f32,
                vy: s.vel.y as f32,
                vz: s.vel.z as f32,
            }));
            out.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: t_ms,
                value: s.arm as f32,
                name: name10("ARM_LEN"),
            }));
            out.push(self.global_position(&s, t_ms));
        }
        if i % d.actuator == 0 {
            let mut actuator = [0f32; 32];
            for (a, w) in actuator.iter_mut().zip(truth.motor_speed) {
                *a = w as f32;
            }
            actuator[4] = truth.servo_angle as f32;
            actuator[5] = truth.arm as f32;
            out.push(MavMessage::ACTUATOR_OUTPUT_STATUS(
                ACTUATOR_OUTPUT_STATUS_DATA {
                    time_usec: t_us,
                    active: 0b11_1111,
                    actuator,
                },
            ));
        }
        if i % d.imu == 0 {
            // Specific force from the last step's velocity change (the
            // ground's reaction included), in FRD.
            let g = self.opts.vehicle.body.gravity;
            let accel = if i == 0 {
                Vector3::zeros()
            } else {
                (truth.vel - self.prev_vel) / dt
            };
            let f = truth.attitude.inverse() * (accel - Vector3::new(0.0, 0.0, g));
            let mag = truth.attitude.inverse() * EARTH_FIELD_NED;
            out.push(MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                time_usec: t_us,
                xacc: f.x as f32,
                yacc: f.y as f32,
                zacc: f.z as f32,
                xgyro: truth.body_rate.x as f32,
                ygyro: truth.body_rate.y as f32,
                zgyro: truth.body_rate.z as f32,
                xmag: mag.x as f32,
                ymag: mag.y as f32,
                zmag: mag.z as f32,
                pressure_alt: (self.opts.home.alt_m - s.pos.z) as f32,
                fields_updated: HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_PRESSURE_ALT,
                ..Default::default()
            }));
        }
        if i % d.attitude == 0 {
            let (roll, pitch, yaw) = s.euler();
            out.push(MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: s.body_rate.x as f32,
                pitchspeed: s.body_rate.y as f32,
                yawspeed: s.body_rate.z as f32,
            }));
        }
        out
    }

    fn global_position(&self, s: &PlantState, t_ms: u32) -> MavMessage {
        const EARTH_RADIUS: f64 = 6_371_000.0;
        let h = self.opts.home;
        let lat = h.lat_deg + (s.pos.x / EARTH_RADIUS).to_degrees();
        let lon =
            h.lon_deg + (s.pos.y / (EARTH_RADIUS * h.lat_deg.to_radians().cos())).to_degrees();
        let (_, _, yaw) = s.euler();
        let hdg = yaw.to_degrees().rem_euclid(360.0);
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: t_ms,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((h.alt_m - s.pos.z) * 1000.0).round() as i32,
            relative_alt: (-s.pos.z * 1000.0).round() as i32,
            vx: (s.vel.x * 100.0).round() as i16,
            vy: (s.vel.y * 100.0).round() as i16,
            vz: (s.vel.z * 100.0).round() as i16,
            hdg: ((hdg * 100.0).round() as u16).min(35999),
        })
    }

    fn heartbeat(&self) -> MavMessage {
        // PX4's custom-mode encoding: main mode << 16 | sub mode << 24.
        let (custom_mode, status) = match self.fc.mode() {
            FlightMode::Idle => (1 << 16, MavState::MAV_STATE_STANDBY),
            FlightMode::OffboardAttitude | FlightMode::OffboardDirect => {
                (6 << 16, MavState::MAV_STATE_ACTIVE)
            }
            FlightMode::Failsafe => ((4 << 16) | (6 << 24), MavState::MAV_STATE_CRITICAL),
        };
        let status = if self.fc.armed() || self.fc.mode() == FlightMode::Failsafe {
            status
        } else {
            MavState::MAV_STATE_STANDBY
        };
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.fc.armed() {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if matches!(
            self.fc.mode(),
            FlightMode::OffboardAttitude | FlightMode::OffboardDirect
        ) {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }
}

/// The Earth's magnetic field in NED, gauss, at the default home (Zurich,
/// about 0.48 G, inclination 63°): the simulated magnetometer reads it
/// rotated into the body frame.
const EARTH_FIELD_NED: Vector3<f64> = Vector3::new(0.216, 0.008, 0.424);

fn target_of(msg: &MavMessage) -> Option<u8> {
    match msg {
        MavMessage::SET_ATTITUDE_TARGET(d) => Some(d.target_system),
        MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => Some(d.target_system),
        MavMessage::COMMAND_LONG(d) => Some(d.target_system),
        _ => None,
    }
}

/// A step setpoint counts for lockstep only when its numbers are finite, so
/// a NaN setpoint is refused without advancing time.
fn valid_setpoint_shape(msg: &MavMessage) -> bool {
    match msg {
        MavMessage::SET_ATTITUDE_TARGET(d) => {
            d.q.iter().all(|x| x.is_finite()) && d.thrust.is_finite()
        }
        MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => d.controls[..4].iter().all(|x| x.is_finite()),
        _ => false,
    }
}
