//! The flight controller as the core sees it: its latest state (with
//! the time each piece arrived), the estimate flown on, home learnt from
//! it, and which of its messages reach the ground stations.

use mavlink::dialects::common::{
    MavModeFlag, MavResult, ATTITUDE_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
};
use nalgebra::UnitQuaternion;

use super::*;
use crate::control::estimator::{ArmSample, Measurement};
use crate::control::Estimate;

/// The latest FC state, each piece with the wall time it arrived.
#[derive(Debug, Default)]
pub(super) struct FcState {
    pub attitude: Option<(ATTITUDE_DATA, Duration)>,
    pub position: Option<(LOCAL_POSITION_NED_DATA, Duration)>,
    /// The latest arm length, with its rate.
    pub arm: Option<ArmSample>,
    pub armed: bool,
    pub stale_reported: bool,
    /// The setpoints answered to the ATTITUDE of this FC time (ms).
    pub setpoints: (u32, Vec<MavMessage>),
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
        self.fc.arm.map_or(self.vehicle.arm.nominal, |a| a.len)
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
                let arm = ArmSample::next(self.fc.arm, n.value as f64, n.time_boot_ms);
                self.fc.arm = Some(arm);
            }
            MavMessage::ATTITUDE(a) => {
                if self.repeat_setpoints(a) {
                    return;
                }
                self.fc.attitude = Some((a.clone(), self.clock));
                self.fs_on_attitude(a);
                self.filter_step(a);
                self.track_fc_clock(a.time_boot_ms);
                self.fs_land_check(a);
                let from = self.out.len();
                self.control_step(a);
                self.fc.setpoints = (
                    a.time_boot_ms,
                    self.out[from..]
                        .iter()
                        .filter_map(|e| match e {
                            Effect::ToFc(m @ MavMessage::SET_ATTITUDE_TARGET(_))
                            | Effect::ToFc(m @ MavMessage::SET_ACTUATOR_CONTROL_TARGET(_)) => {
                                Some(m.clone())
                            }
                            _ => None,
                        })
                        .collect(),
                );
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

    /// An ATTITUDE with the time of the last control step (a lockstep
    /// SITL that did not hear the answer in time sends its state again):
    /// the same setpoints again, not a second control step on one state,
    /// which would move the controller's and the governor's state on by a
    /// period the vehicle never flew and restart nothing the FC holds.
    fn repeat_setpoints(&mut self, a: &ATTITUDE_DATA) -> bool {
        let (t_ms, sent) = &self.fc.setpoints;
        let repeat = !sent.is_empty()
            && *t_ms == a.time_boot_ms
            && self
                .fc
                .attitude
                .as_ref()
                .is_some_and(|(last, _)| last.time_boot_ms == a.time_boot_ms);
        if repeat {
            for m in sent.clone() {
                self.send_fc(&m);
            }
        }
        repeat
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

    /// The pilot's estimator steps on each ATTITUDE with the latest
    /// LOCAL_POSITION_NED and ARM_LEN (the FC's messages carry sensor noise
    /// a real autopilot's EKF would have removed).
    pub(super) fn filter_step(&mut self, a: &ATTITUDE_DATA) {
        let Some((p, _)) = self.fc.position.as_ref() else {
            return;
        };
        let arm = self.fc.arm.unwrap_or(ArmSample {
            len: self.vehicle.arm.nominal,
            rate: 0.0,
            t_ms: 0,
        });
        let m = Measurement {
            t: a.time_boot_ms as f64 / 1000.0,
            attitude: UnitQuaternion::from_euler_angles(
                a.roll as f64,
                a.pitch as f64,
                a.yaw as f64,
            ),
            body_rate: Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64),
            pos: Vector3::new(p.x as f64, p.y as f64, p.z as f64),
            vel: Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64),
            pos_t: p.time_boot_ms as f64 / 1000.0,
            arm: arm.len,
            arm_rate: arm.rate,
        };
        self.pilot.observe(&m);
    }

    /// The estimate to fly on at this ATTITUDE: none without an arm
    /// length, or on a position older than the timeout (FC time).
    pub(super) fn estimate(&self, a: &ATTITUDE_DATA) -> Option<Estimate> {
        let (p, _) = self.fc.position.as_ref()?;
        self.fc.arm?;
        let age = (a.time_boot_ms as f64 - p.time_boot_ms as f64) / 1000.0;
        if age > self.param("FS_FC_TIMEOUT") as f64 {
            return None;
        }
        let t = a.time_boot_ms as f64 / 1000.0;
        self.pilot.estimate().filter(|e| e.t == t)
    }
}
