//! Ground-station messages into the core: the mission and parameter
//! protocols, mode requests, and commands (COMMAND_LONG / COMMAND_INT),
//! one handler per command family, each answered with its COMMAND_ACK.

use mavlink::dialects::common::{MavResult, COMMAND_ACK_DATA};

use super::commander::Refusal;
use super::px4_mode::ModeRequest;
use super::streams::{
    ATTITUDE_ID, AUTOPILOT_VERSION_ID, AVAILABLE_MODES_ID, HOME_POSITION_ID, LOCAL_POSITION_ID,
    NAMED_VALUE_FLOAT_ID, POSITION_TARGET_ID,
};
use super::*;
use crate::gcs::command::{CommandCheck, RawCommand};
use crate::gcs::params::ParamEvent;

/// MAV_RESULT_UNSUPPORTED on the wire.
const RESULT_UNSUPPORTED: u8 = 3;

/// A command with its parameters as floats, whether it came as
/// COMMAND_LONG or COMMAND_INT (x, y as given, z as param7).
pub(super) struct Cmd {
    pub command: MavCmd,
    pub p: [f32; 7],
}

impl Core {
    pub(super) fn on_gcs(&mut self, ev: LinkEvent) {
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
                        self.out.push(Effect::RawCommandAck {
                            to: from,
                            command: c.command,
                            result: RESULT_UNSUPPORTED,
                        });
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
                self.gcs_heartbeat = Some(self.now());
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

    fn command(&mut self, peer: PeerId, from: Remote, check: CommandCheck, cmd: Cmd) {
        let ack = match check {
            CommandCheck::InProgress => return,
            CommandCheck::Repeat(ack) => ack,
            CommandCheck::Execute => {
                let texts = self.texts.last();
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
        self.send_peer(peer, MavMessage::COMMAND_ACK(ack));
        for (p, m) in std::mem::take(&mut self.after_ack) {
            self.send_peer(p, m);
        }
    }

    /// Perform a checked command: the result for its COMMAND_ACK.
    fn execute(&mut self, from: Remote, cmd: &Cmd) -> MavResult {
        let p = cmd.p;
        let r = match cmd.command {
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
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => return self.set_mission_current(cmd),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => return self.request_message(from, p[0], p[1]),
            MavCmd::MAV_CMD_GET_HOME_POSITION => {
                let m = self.home_position();
                return self.reply_after_ack(from, m.into_iter().collect());
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let m = self.autopilot_version();
                return self.reply_after_ack(from, vec![m]);
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => return self.set_message_interval(p[0], p[1]),
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.outcome(cmd, r)
    }

    /// A commander transition's result: a refusal is said (STATUSTEXT).
    fn outcome(&mut self, cmd: &Cmd, r: Result<(), Refusal>) -> MavResult {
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

    /// DO_SET_MISSION_CURRENT: not inside the trajectory being flown.
    fn set_mission_current(&mut self, cmd: &Cmd) -> MavResult {
        let item = cmd.p[0];
        let r = if self.mode == FlightMode::Mission {
            Err(Refusal::Other(
                "cannot jump inside the trajectory being flown".into(),
            ))
        } else if item >= 0.0 && self.mp.set_current(item as u16) {
            let m = self.mission_current();
            self.send_gcs(&m);
            Ok(())
        } else if item >= 0.0 && self.mp.current() == item as u16 {
            Ok(())
        } else {
            return MavResult::MAV_RESULT_DENIED;
        };
        self.outcome(cmd, r)
    }

    /// REQUEST_MESSAGE: the message `id` (param2 the AVAILABLE_MODES index).
    fn request_message(&mut self, from: Remote, id: f32, p2: f32) -> MavResult {
        let id = id as u32;
        let msgs = if id == AUTOPILOT_VERSION_ID {
            vec![self.autopilot_version()]
        } else if id == AVAILABLE_MODES_ID {
            modes::available_modes(p2)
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
        self.reply_after_ack(from, msgs)
    }

    /// Replies sent after the COMMAND_ACK, the order senders expect;
    /// nothing to send: not possible now.
    fn reply_after_ack(&mut self, from: Remote, msgs: Vec<MavMessage>) -> MavResult {
        if msgs.is_empty() {
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.after_ack
            .extend(msgs.into_iter().map(|m| (from.peer, m)));
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// SET_MESSAGE_INTERVAL (checked by `access`): -1 off, 0 the default.
    fn set_message_interval(&mut self, id: f32, us: f32) -> MavResult {
        let now = self.clock;
        let Some(s) = self.streams.get_mut(&(id as u32)) else {
            return MavResult::MAV_RESULT_DENIED;
        };
        s.interval = if us < 0.0 {
            None
        } else if us == 0.0 {
            Some(s.default)
        } else {
            Some(Duration::from_micros(us as u64))
        };
        s.next = now;
        MavResult::MAV_RESULT_ACCEPTED
    }
}
