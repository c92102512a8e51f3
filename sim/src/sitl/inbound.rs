//! What the SITL receives: frames counted (bad ones too), filtered by
//! target, checked against the lockstep step, queued for the latency and
//! handed to the flight controller.

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MessageData};
use morphlink_wire::frame::{Parsed, Unparsed};
use morphlink_wire::payload::{CommandAckView, CommandView};

use super::Sitl;
use crate::fc::FlightController;

pub(super) struct Pending {
    at: f64,
    header: MavHeader,
    msg: MavMessage,
}

impl Sitl {
    /// Queue the messages of what one read brought (a datagram, or the
    /// frames a serial read completed). Returns whether it carried the
    /// setpoint of lockstep step `step_ms`.
    pub(super) fn frames(&mut self, items: Vec<Parsed>, t: f64, step_ms: Option<u64>) -> bool {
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
    pub(super) fn deliver(&mut self, t: f64) {
        while let Some(p) = self.pending.front() {
            if p.at > t + 1e-9 {
                break;
            }
            let p = self.pending.pop_front().expect("front exists");
            if let MavMessage::COMMAND_LONG(c) = &p.msg {
                if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    let ack = self.set_interval(&p.header, c);
                    self.link.send(&ack);
                    continue;
                }
            }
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
}

impl Sitl {
    /// MAV_CMD_SET_MESSAGE_INTERVAL (param1 the message id, param2 the
    /// interval in µs, 0 = the rate the SITL was started with) for the
    /// streams that are not the lockstep step: LOCAL_POSITION_NED (with
    /// ARM_LEN and GLOBAL_POSITION_INT), HIGHRES_IMU, ACTUATOR_OUTPUT_STATUS.
    /// Anything else, or a rate above the physics rate, is DENIED.
    fn set_interval(&mut self, from: &MavHeader, c: &COMMAND_LONG_DATA) -> MavMessage {
        let (id, us) = (c.param1 as u32, c.param2 as f64);
        let started = self.opts.rates;
        let slot = match id {
            LOCAL_POSITION_NED_DATA::ID => Some((&mut self.div.position, started.position)),
            HIGHRES_IMU_DATA::ID => Some((&mut self.div.imu, started.imu)),
            ACTUATOR_OUTPUT_STATUS_DATA::ID => Some((&mut self.div.actuator, started.actuator)),
            _ => None,
        };
        let dt = self.opts.plant.dt;
        let result = match slot {
            Some((div, default)) => {
                let rate = if us == 0.0 { default } else { 1e6 / us };
                match super::period_steps(rate, dt, "message interval") {
                    Ok(steps) if us >= 0.0 => {
                        *div = steps;
                        tracing::info!("message {id} at {:.0} Hz", 1.0 / (steps as f64 * dt));
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    _ => MavResult::MAV_RESULT_DENIED,
                }
            }
            None => MavResult::MAV_RESULT_DENIED,
        };
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: from.system_id as u8,
            target_component: from.component_id,
        })
    }
}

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
