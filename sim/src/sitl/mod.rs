//! The SITL's main loop: plant + flight controller + MAVLink link, paced by
//! the wall clock (`speed` × real time) or in lockstep with the client.
//! See `sim/README.md` for the messages and the lockstep protocol.
//!
//! Here: the loop and its pacing (wall clock, lockstep, stall) and the
//! summary; `options` holds what it is started with, `inbound` the
//! message handling, `telemetry` what it sends, `truth_log` the CSV.

mod inbound;
mod options;
mod telemetry;
mod truth_log;

pub use options::{Home, Rates, SitlOptions, Stall};
pub use truth_log::TRUTH_HEADER;

use crate::estimator::{Filter, Measurement};
use crate::fc::{FlightController, FlightMode};
use crate::link::{Link, LinkCounters};
use crate::plant::{ActuatorCommand, Plant, PlantError, PlantState};
use mavlink::dialects::common::MavMessage;
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use inbound::Pending;
use truth_log::TruthLog;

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
    /// The FC's state estimator and the state it reports.
    estimator: Option<Filter>,
    reported: PlantState,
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
        if let Some(tau) = opts.estimator_time_constant {
            check(
                "estimator time constant",
                tau,
                tau.is_finite() && tau > 0.0,
                "must be > 0",
            )?;
        }
        let fc = FlightController::new(&opts.vehicle, opts.fc_config);
        let cmd = ActuatorCommand::stopped(&opts.vehicle, opts.vehicle.arm.nominal);
        Ok(Self {
            reported: plant.measured(),
            estimator: None,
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
            self.estimate();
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

    /// The FC's estimator steps on this physics step's sensor readings
    /// (through a stall too: the FC keeps flying); `reported` is what the
    /// telemetry says.
    fn estimate(&mut self) {
        let m = self.plant.measured();
        self.reported = m;
        let Some(tau) = self.opts.estimator_time_constant else {
            return;
        };
        let sample = Measurement {
            t: m.t,
            attitude: m.attitude,
            body_rate: m.body_rate,
            pos: m.pos,
            vel: m.vel,
            pos_t: m.t,
            arm: m.arm,
            arm_rate: m.arm_rate,
        };
        let stepped = self.estimator.as_mut().is_some_and(|f| f.step(&sample));
        if !stepped {
            self.estimator = Some(Filter::start(&sample, tau));
        }
        let f = self.estimator.as_ref().expect("just set");
        (self.reported.pos, self.reported.attitude) = (f.position(), f.attitude());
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
}
