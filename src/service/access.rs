//! The service's side of access control: applies [`super::route`]'s
//! decision to each ground-station frame (forward, refuse with the answer
//! the protocol expects and a STATUSTEXT reason, or drop), checks every
//! command parameter the service reads before acting on it, and applies
//! the access parameters (who may command, pass-through, peers, mission
//! size).

use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavMissionResult, MavMissionType, MavResult, MavSeverity, COMMAND_ACK_DATA,
    MISSION_ACK_DATA,
};
use mavlink::Message;

use super::commands::Cmd;
use super::params::LIST_SLOTS;
use super::route::{list_param, route, Inbound, RefusalNotices, Refused, Route, RoutePolicy};
use super::{Core, Effect};
use crate::gcs::command::{check_params, ParamRule, RawCommand};
use crate::gcs::Remote;
use crate::link::{LinkEvent, PeerPolicy};

/// MAV_RESULT_DENIED on the wire.
const RESULT_DENIED: u8 = 4;
/// Shortest and longest stream interval SET_MESSAGE_INTERVAL may set, µs
/// (250 Hz, the fastest telemetry rate; 0.1 Hz).
pub const INTERVAL_MIN_US: f32 = 4_000.0;
pub const INTERVAL_MAX_US: f32 = 10_000_000.0;
/// HEARTBEAT may not be turned off or slowed below 1 Hz: every ground
/// station (and its link-loss logic) relies on it, and the stream rates are
/// shared by all ground stations.
pub const HEARTBEAT_INTERVAL_MAX_US: f32 = 1_000_000.0;

/// What access control keeps between frames.
#[derive(Debug, Default)]
pub struct Access {
    pub policy: RoutePolicy,
    pub notices: RefusalNotices,
}

impl Core {
    /// Whether the service's own handlers should see `ev`; otherwise it was
    /// forwarded to the FC, refused or dropped here.
    pub(super) fn admit(&mut self, ev: &LinkEvent) -> bool {
        let inbound = Inbound::of(ev);
        match route(&self.access.policy, &inbound) {
            Route::Service => true,
            Route::Forward => {
                self.out.push(Effect::ForwardToFc(ev.raw.clone()));
                false
            }
            Route::Refuse(r) => {
                self.refuse(ev, &inbound, r);
                false
            }
            Route::Drop(why) => {
                tracing::trace!(
                    msg_id = inbound.msg_id,
                    ?why,
                    "ground-station frame dropped"
                );
                false
            }
        }
    }

    /// A message the service consumes but has no handler for (yet).
    pub(super) fn refuse_unhandled(&mut self, ev: &LinkEvent) {
        let inbound = Inbound::of(ev);
        self.refuse(ev, &inbound, Refused::NotPassedThrough);
    }

    /// Answer a refused frame as its protocol expects (COMMAND_ACK /
    /// MISSION_ACK DENIED, PARAM_VALUE with the value unchanged) and tell
    /// the sender why (at most once a second per sender and message).
    fn refuse(&mut self, ev: &LinkEvent, inbound: &Inbound, why: Refused) {
        let from = Remote::of(ev);
        let mission_ack = |mission_type: MavMissionType| {
            MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: from.system_id,
                target_component: from.component_id,
                mavtype: MavMissionResult::MAV_MISSION_DENIED,
                mission_type,
                ..Default::default()
            })
        };
        let answer = match &ev.msg {
            Ok(MavMessage::COMMAND_LONG(c)) => Some(self.denied_ack(from, c.command)),
            Ok(MavMessage::COMMAND_INT(c)) => Some(self.denied_ack(from, c.command)),
            Ok(MavMessage::MISSION_COUNT(d)) => Some(mission_ack(d.mission_type)),
            Ok(MavMessage::MISSION_CLEAR_ALL(d)) => Some(mission_ack(d.mission_type)),
            Ok(MavMessage::MISSION_WRITE_PARTIAL_LIST(d)) => Some(mission_ack(d.mission_type)),
            Ok(MavMessage::MISSION_ITEM_INT(d)) => Some(mission_ack(d.mission_type)),
            // The value unchanged, as the protocol answers a refused set
            // (only when it was addressed to us).
            Ok(MavMessage::PARAM_SET(d)) if why == Refused::SenderNotAllowed => self
                .params
                .table()
                .index_of(&crate::gcs::char_array_text(&d.param_id[..]))
                .and_then(|i| self.params.param_value(i)),
            Err(raw) => {
                if let Some(c) = RawCommand::of(raw) {
                    self.out.push(Effect::RawCommandAck {
                        to: from,
                        command: c.command,
                        result: RESULT_DENIED,
                    });
                }
                None
            }
            _ => None,
        };
        if let Some(m) = answer {
            self.send_peer(ev.peer, m);
        }
        let name = match &ev.msg {
            Ok(m) => m.message_name().to_string(),
            Err(_) => format!("message {}", inbound.msg_id),
        };
        self.tell_sender(ev, inbound.msg_id, &why.text(&name, inbound));
    }

    /// A warning to the sender of `ev` only (not every ground station), at
    /// most once a second per sender and message id: a flood of refused
    /// frames is not answered by a flood of texts (nor of log lines).
    pub(super) fn tell_sender(&mut self, ev: &LinkEvent, msg_id: u32, text: &str) {
        let from = Remote::of(ev);
        let now = self.now();
        if !self
            .access
            .notices
            .tell(now, (from.system_id, from.component_id), msg_id)
        {
            return;
        }
        tracing::warn!(sender = from.system_id, "{text}");
        for m in self.texts.text(MavSeverity::MAV_SEVERITY_WARNING, text) {
            self.send_peer(ev.peer, m);
        }
    }

    fn denied_ack(&self, from: Remote, command: MavCmd) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result: MavResult::MAV_RESULT_DENIED,
            target_system: from.system_id,
            target_component: from.component_id,
            ..Default::default()
        })
    }

    /// The rules for every parameter the service reads of `command`.
    fn command_rules(&self, command: MavCmd) -> Vec<(usize, &'static str, ParamRule)> {
        use ParamRule::*;
        let tko_max = self.param("TKO_ALT_MAX");
        match command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                // Force: 21196 forces; anything else, NaN included (MAVSDK sends
                // NaN for parameters it leaves unset), does not.
                vec![
                    (0, "arm", OneOf(&[0.0, 1.0])),
                    (1, "force", UnsetOr(f32::MIN, f32::MAX)),
                ]
            }
            // NaN or 0: TKO_ALT.
            MavCmd::MAV_CMD_NAV_TAKEOFF => vec![(6, "altitude", UnsetOr(0.0, tko_max))],
            MavCmd::MAV_CMD_MISSION_START => vec![(0, "first item", UnsetOr(0.0, 65_535.0))],
            MavCmd::MAV_CMD_DO_SET_MODE => vec![
                (0, "base mode", Integer(0.0, 255.0)),
                (1, "custom main mode", Integer(0.0, 255.0)),
                (2, "custom sub mode", UnsetOr(0.0, 255.0)),
            ],
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                vec![(0, "item", Integer(0.0, 65_535.0))]
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => vec![(0, "message id", Integer(0.0, 16_777_215.0))],
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => vec![
                (0, "message id", Integer(0.0, 16_777_215.0)),
                (1, "interval", Range(-1.0, INTERVAL_MAX_US)),
            ],
            _ => Vec::new(),
        }
    }

    /// Why the service will not act on `cmd`, if it will not: a parameter
    /// it reads is NaN, infinite or out of range, or a stream interval
    /// would switch off what every ground station needs.
    pub(super) fn check_command(&self, cmd: &Cmd) -> Result<(), String> {
        check_params(&self.command_rules(cmd.command), &cmd.p)?;
        if cmd.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
            let (id, us) = (cmd.p[0] as u32, cmd.p[1]);
            if !self.streams.contains_key(&id) {
                return Err(format!("message {id} is not a stream of this vehicle"));
            }
            if us > 0.0 && us < INTERVAL_MIN_US {
                return Err(format!(
                    "interval {us} us is shorter than {INTERVAL_MIN_US} us (250 Hz)"
                ));
            }
            if us != 0.0 && us > -1.0 && us < 0.0 {
                return Err(format!(
                    "interval {us}: -1 disables, 0 restores the default"
                ));
            }
            if id == super::route::HEARTBEAT && (us == -1.0 || us > HEARTBEAT_INTERVAL_MAX_US) {
                return Err(
                    "HEARTBEAT stays at 1 Hz or faster: all ground stations share it".into(),
                );
            }
        }
        Ok(())
    }

    /// After `execute`: a refusal that sent no reason of its own gets one,
    /// so every refused command carries a STATUSTEXT.
    pub(super) fn explain(&mut self, cmd: &Cmd, result: MavResult, text_before: u16) {
        if result == MavResult::MAV_RESULT_ACCEPTED || self.texts.last() != text_before {
            return;
        }
        let why = match result {
            MavResult::MAV_RESULT_UNSUPPORTED => "not supported",
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => "not possible now",
            _ => "refused",
        };
        self.text(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("{:?} {why}", cmd.command),
        );
    }

    /// Apply the access parameters (at start and when one changes).
    pub(super) fn apply_access_params(&mut self) {
        let list = |svc: &Core, prefix: &str, max: f32| {
            let v: Vec<f32> = (1..=LIST_SLOTS)
                .map(|i| svc.param(&format!("{prefix}{i}")))
                .collect();
            list_param(&v, max)
        };
        self.access.policy = RoutePolicy {
            system_id: self.system_id,
            commanders: list(self, "GCS_SYSID_", 255.0)
                .into_iter()
                .map(|v| v as u8)
                .collect(),
            pass_through: list(self, "FWD_MSG_ID_", 16_777_215.0),
        };
        self.out.push(Effect::PeerPolicy(PeerPolicy {
            timeout: Duration::from_secs_f32(self.param("LNK_PEER_TMO")),
            max: self.param("LNK_PEER_MAX") as usize,
        }));
        self.mp.set_max_items(self.param("MIS_MAX_ITEMS") as u16);
    }
}
