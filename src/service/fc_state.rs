//! The flight controller as the core sees it: its latest state (with
//! the time each piece arrived), the estimate flown on, home learnt from
//! it, and which of its messages reach the ground stations.

use mavlink::dialects::common::{
    MavModeFlag, MavResult, ATTITUDE_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
};
use nalgebra::UnitQuaternion;

use super::*;
use crate::control::estimator::Complementary;
use crate::control::Estimate;

/// The latest FC state, each piece with the wall time it arrived.
#[derive(Debug, Default)]
pub(super) struct FcState {
    pub attitude: Option<(ATTITUDE_DATA, Duration)>,
    pub position: Option<(LOCAL_POSITION_NED_DATA, Duration)>,
    /// Arm length (m), its rate (m/s) and the FC time (ms) it was measured.
    pub arm: Option<(f64, f64, u32)>,
    pub armed: bool,
    pub stale_reported: bool,
    /// Filtered position and attitude, the FC time (ms) of the last
    /// attitude step and of the last position fix used.
    pub filter: Option<(Complementary, u32, u32)>,
}

impl Core {
    pub(super) fn fc_fresh(&self) -> bool {
        let t = Duration::from_secs_f32(self.param("FS_FC_TIMEOUT").max(0.5));
        let fresh = |at: Duration| self.clock.saturating_sub(at) <= t;
        self.fc.attitude.as_ref().is_some_and(|(_, at)| fresh(*at))
            && self.fc.position.as_ref().is_some_and(|(_, at)| fresh(*at))
            && self.fc.arm.is_some()
    }

    pub(super) fn fc_pos(&self) -> Option<Vector3<f64>> {
        self.fc
            .position
            .as_ref()
            .map(|(p, _)| Vector3::new(p.x as f64, p.y as f64, p.z as f64))
    }

    pub(super) fn fc_time(&self) -> f64 {
        self.fc
            .attitude
            .as_ref()
            .map_or(0.0, |(a, _)| a.time_boot_ms as f64 / 1000.0)
    }

    pub(super) fn current_arm(&self) -> f64 {
        self.fc.arm.map_or(self.vehicle.arm.nominal, |a| a.0)
    }

    pub(super) fn on_fc(&mut self, ev: LinkEvent) {
        let msg = match &ev.msg {
            Ok(m) => m,
            Err(raw) => {
                if fc_forward::passes(raw.msg_id) {
                    self.forward_to_gcs(&ev.raw);
                }
                return;
            }
        };
        self.sensors.on_fc(msg, self.clock);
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
                self.fc.position = Some((p.clone(), self.clock));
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
                self.fc.attitude = Some((a.clone(), self.clock));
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
        let now = self.clock;
        if self
            .forwarded
            .get(&id)
            .is_none_or(|at| now.saturating_sub(*at) >= min)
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
            self.send_gcs(&m);
        }
    }

    /// HOME_POSITION for the ground stations: home is the local NED origin.
    pub(super) fn home_position(&self) -> Option<MavMessage> {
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
        let (t, now) = (time_boot_ms as f64 / 1000.0, self.clock);
        match self.fc_clock {
            Some((t0, w0)) if now.saturating_sub(w0) >= Duration::from_secs(1) => {
                let rate = (t - t0) / (now - w0).as_secs_f64();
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

    fn forward_to_gcs(&mut self, raw: &[u8]) {
        self.out.push(Effect::ForwardToGcs(raw.to_vec()));
    }

    /// Advance the complementary filter to this ATTITUDE: integrate the
    /// latest velocity and these body rates, then pull toward the measured
    /// attitude and, when a new LOCAL_POSITION_NED came, toward it
    /// (extrapolated to now with its velocity). The FC's messages carry
    /// sensor noise a real autopilot's EKF would have removed.
    pub(super) fn filter_step(&mut self, a: &ATTITUDE_DATA) {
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

    pub(super) fn estimate(&self, a: &ATTITUDE_DATA) -> Option<Estimate> {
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
}
