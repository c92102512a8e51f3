//! Who may command the vehicle: the routing decision for every frame a
//! ground station sends (pure, no I/O).
//!
//! The service is the vehicle's only command surface (INTERFACES.md §4).
//! A frame from a ground station is either handled by the service, passed
//! on to the flight controller because it only reads (parameter reads,
//! PING, TIMESYNC, log listing), refused, or dropped. Nothing that
//! commands — whatever component it is addressed to — is passed on,
//! unless its message id is on the pass-through allow-list
//! (`FWD_MSG_ID_1..4`, empty by default). Only frames whose CRC was
//! checked reach this point; an unknown message id (no CRC_EXTRA, so no
//! CRC check) is dropped and counted. When `GCS_SYSID_1..4` name any
//! system ids, only those senders may command; the others are refused.

use std::collections::HashMap;
use std::time::Duration;

use mavlink::Message;

use crate::gcs::command::RawCommand;
use crate::link::LinkEvent;

pub const HEARTBEAT: u32 = 0;
pub const SET_MODE: u32 = 11;
pub const PARAM_REQUEST_READ: u32 = 20;
pub const PARAM_REQUEST_LIST: u32 = 21;
pub const PARAM_SET: u32 = 23;
pub const MISSION_REQUEST_PARTIAL_LIST: u32 = 37;
pub const MISSION_WRITE_PARTIAL_LIST: u32 = 38;
pub const MISSION_ITEM: u32 = 39;
pub const MISSION_REQUEST: u32 = 40;
pub const MISSION_SET_CURRENT: u32 = 41;
pub const MISSION_REQUEST_LIST: u32 = 43;
pub const MISSION_COUNT: u32 = 44;
pub const MISSION_CLEAR_ALL: u32 = 45;
pub const MISSION_ACK: u32 = 47;
pub const MISSION_REQUEST_INT: u32 = 51;
pub const MISSION_ITEM_INT: u32 = 73;
pub const COMMAND_INT: u32 = 75;
pub const COMMAND_LONG: u32 = 76;
pub const SETUP_SIGNING: u32 = 256;

/// Messages the service itself consumes when addressed to it.
const SERVICE: [u32; 18] = [
    HEARTBEAT,
    SET_MODE,
    PARAM_REQUEST_READ,
    PARAM_REQUEST_LIST,
    PARAM_SET,
    MISSION_REQUEST_PARTIAL_LIST,
    MISSION_WRITE_PARTIAL_LIST,
    MISSION_ITEM,
    MISSION_REQUEST,
    MISSION_SET_CURRENT,
    MISSION_REQUEST_LIST,
    MISSION_COUNT,
    MISSION_CLEAR_ALL,
    MISSION_ACK,
    MISSION_REQUEST_INT,
    MISSION_ITEM_INT,
    COMMAND_INT,
    COMMAND_LONG,
];

/// Of those, the ones that change something (a sender not allowed to
/// command gets them refused).
const SERVICE_WRITES: [u32; 10] = [
    SET_MODE,
    PARAM_SET,
    MISSION_WRITE_PARTIAL_LIST,
    MISSION_ITEM,
    MISSION_SET_CURRENT,
    MISSION_COUNT,
    MISSION_CLEAR_ALL,
    MISSION_ITEM_INT,
    COMMAND_INT,
    COMMAND_LONG,
];

/// Messages that only read and may go on to the flight controller:
/// PING, PARAM_REQUEST_READ/LIST and PARAM_EXT_REQUEST_READ/LIST (to the
/// FC's own components), RADIO_STATUS, TIMESYNC, LOG_REQUEST_LIST/DATA/END,
/// AUTOPILOT_VERSION_REQUEST. Everything else is treated as commanding:
/// a new message kind is refused until someone decides it is harmless.
const READ_ONLY: [u32; 11] = [4, 20, 21, 109, 111, 117, 119, 122, 183, 320, 321];

/// The routing policy (from parameters).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RoutePolicy {
    /// Our (the vehicle's) system id: also the FC's, to a ground station.
    pub system_id: u8,
    /// System ids allowed to command; empty: any.
    pub commanders: Vec<u8>,
    /// Message ids passed on to the FC even though they command.
    pub pass_through: Vec<u32>,
}

/// Who a frame is from and to, as far as routing cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inbound {
    pub msg_id: u32,
    /// The dialect parsed it (known id, fields in range).
    pub parsed: bool,
    /// The CRC was checked: false only for ids the dialect does not know.
    pub known_id: bool,
    pub sender: u8,
    pub target_system: Option<u8>,
    pub target_component: Option<u8>,
}

impl Inbound {
    /// Read the routing facts from a received frame.
    pub fn of(ev: &LinkEvent) -> Inbound {
        let sender = ev.header.system_id as u8;
        match &ev.msg {
            Ok(m) => Inbound {
                msg_id: m.message_id(),
                parsed: true,
                known_id: true,
                sender,
                target_system: m.target_system_id(),
                target_component: m.target_component_id(),
            },
            Err(raw) => {
                let cmd = RawCommand::of(raw);
                Inbound {
                    msg_id: raw.msg_id,
                    parsed: false,
                    known_id: !matches!(raw.reason, crate::link::Unparsed::UnknownId),
                    sender,
                    target_system: cmd.map(|c| c.target_system),
                    target_component: cmd.map(|c| c.target_component),
                }
            }
        }
    }
}

/// Why a frame was refused (the sender is told).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// A commanding message not handled by the service and not on the
    /// pass-through list (e.g. a COMMAND_LONG to component 2).
    NotPassedThrough,
    /// The sender's system id is not on the `GCS_SYSID_*` list.
    SenderNotAllowed,
    /// SETUP_SIGNING: keys are set with `--signing-key`, never over the air.
    SetupSigning,
}

/// Why a frame was dropped without an answer (counted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dropped {
    /// Message id outside the dialect: its CRC cannot be checked.
    UnknownId,
    /// Known id that did not parse (a field outside its enum).
    Unparseable,
    /// Addressed to another system.
    OtherSystem,
    /// A HEARTBEAT (or read) from a sender not allowed to command: it
    /// does not count as "the ground station is there" for failsafes.
    NotCommander,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// The service's own handlers.
    Service,
    /// On to the flight controller, unchanged.
    Forward,
    Refuse(Refused),
    Drop(Dropped),
}

fn addressed_to_us(p: &RoutePolicy, i: &Inbound) -> bool {
    i.target_system.is_none_or(|s| s == p.system_id || s == 0)
}

/// The service's components: 1 (the autopilot, as ground stations see
/// it) and 0 (broadcast); messages without a component are ours too.
fn service_component(i: &Inbound) -> bool {
    i.target_component.is_none_or(|c| c == 0 || c == 1)
}

/// Decide what to do with one frame from a ground station.
pub fn route(p: &RoutePolicy, i: &Inbound) -> Route {
    if !i.known_id {
        return Route::Drop(Dropped::UnknownId);
    }
    if i.msg_id == SETUP_SIGNING {
        return Route::Refuse(Refused::SetupSigning);
    }
    if !addressed_to_us(p, i) {
        return Route::Drop(Dropped::OtherSystem);
    }
    let commander = p.commanders.is_empty() || p.commanders.contains(&i.sender);
    let is_service = SERVICE.contains(&i.msg_id);
    let read_only =
        READ_ONLY.contains(&i.msg_id) || (is_service && !SERVICE_WRITES.contains(&i.msg_id));
    if !commander {
        if read_only {
            // Reads are answered (an observer may watch), but a
            // HEARTBEAT does not keep the GCS-loss failsafe quiet.
            if i.msg_id == HEARTBEAT {
                return Route::Drop(Dropped::NotCommander);
            }
        } else {
            return Route::Refuse(Refused::SenderNotAllowed);
        }
    }
    if is_service && service_component(i) {
        return Route::Service;
    }
    if !i.parsed {
        // Its fields cannot be read, so it cannot be judged harmless.
        return if is_service || !read_only {
            Route::Refuse(Refused::NotPassedThrough)
        } else {
            Route::Drop(Dropped::Unparseable)
        };
    }
    if read_only || p.pass_through.contains(&i.msg_id) {
        return Route::Forward;
    }
    Route::Refuse(Refused::NotPassedThrough)
}

impl Refused {
    /// The STATUSTEXT the sender gets.
    pub fn text(self, msg_name: &str, i: &Inbound) -> String {
        match self {
            Refused::NotPassedThrough => {
                let to = i
                    .target_component
                    .map_or(String::new(), |c| format!(" to component {c}"));
                format!("{msg_name}{to} refused: commands reach the FC only through this service")
            }
            Refused::SenderNotAllowed => format!(
                "{msg_name} refused: system {} may not command (GCS_SYSID_*)",
                i.sender
            ),
            Refused::SetupSigning => {
                "SETUP_SIGNING refused: the key is set with --signing-key".to_string()
            }
        }
    }
}

/// Tells each sender about the refusal of a given message once, however
/// often it retries: told again only after `quiet` without that message
/// from it (a new session). A flood of refused frames is not answered by a
/// flood of STATUSTEXT (nor of log lines), and neither is a client's slow
/// retry loop: MAVProxy re-sends its FILE_TRANSFER_PROTOCOL requests every
/// 2 s for 13 s after connecting. Bounded: forgets everything when full.
#[derive(Debug)]
pub struct RefusalNotices {
    quiet: Duration,
    /// When each (sender, component, message id) was last refused.
    last: HashMap<(u8, u8, u32), Duration>,
    /// Refusals in total, told or not.
    pub refused: u64,
}

const NOTICES_MAX: usize = 1024;

impl Default for RefusalNotices {
    fn default() -> Self {
        Self {
            quiet: Duration::from_secs(30),
            last: HashMap::new(),
            refused: 0,
        }
    }
}

impl RefusalNotices {
    /// Count a refusal; true when the sender should be told now.
    pub fn tell(&mut self, now: Duration, sender: (u8, u8), msg_id: u32) -> bool {
        self.refused += 1;
        let key = (sender.0, sender.1, msg_id);
        if self.last.len() >= NOTICES_MAX && !self.last.contains_key(&key) {
            self.last.clear();
        }
        // Every refusal renews the stamp: a retry loop stays one session.
        let before = self.last.insert(key, now);
        before.is_none_or(|at| now.saturating_sub(at) >= self.quiet)
    }
}

/// Parameter values of a list (`NAME_1..4`): the integers in 1..=max,
/// 0 or out-of-range slots unused.
pub fn list_param(values: &[f32], max: f32) -> Vec<u32> {
    values
        .iter()
        .filter(|v| v.is_finite() && **v >= 1.0 && **v <= max && v.fract() == 0.0)
        .map(|v| *v as u32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> RoutePolicy {
        RoutePolicy {
            system_id: 1,
            ..Default::default()
        }
    }

    fn msg(msg_id: u32, ts: Option<u8>, tc: Option<u8>) -> Inbound {
        Inbound {
            msg_id,
            parsed: true,
            known_id: true,
            sender: 255,
            target_system: ts,
            target_component: tc,
        }
    }

    #[test]
    fn commands_to_any_component_never_reach_the_fc() {
        let p = policy();
        // To the service's component (1 or 0): handled by the service.
        for c in [0, 1] {
            assert_eq!(
                route(&p, &msg(COMMAND_LONG, Some(1), Some(c))),
                Route::Service
            );
        }
        // To component 2, 191, 250 (the FC behind the service): refused.
        for c in [2, 191, 250] {
            for id in [COMMAND_LONG, COMMAND_INT, MISSION_COUNT, PARAM_SET] {
                assert_eq!(
                    route(&p, &msg(id, Some(1), Some(c))),
                    Route::Refuse(Refused::NotPassedThrough),
                    "{id} to {c}"
                );
            }
        }
        // Setpoints, actuators, RC override, FTP, GPS injection, manual control.
        for id in [84, 86, 82, 139, 70, 110, 232, 69, 66, 2] {
            let r = route(&p, &msg(id, Some(1), Some(1)));
            assert!(matches!(r, Route::Refuse(_)), "{id}: {r:?}");
        }
        // Broadcast system id 0 is addressed to us too.
        assert_eq!(
            route(&p, &msg(84, Some(0), Some(0))),
            Route::Refuse(Refused::NotPassedThrough)
        );
    }

    #[test]
    fn the_pass_through_list_names_what_may_go_on() {
        let mut p = policy();
        p.pass_through = vec![84];
        assert_eq!(route(&p, &msg(84, Some(1), Some(1))), Route::Forward);
        assert_eq!(
            route(&p, &msg(86, Some(1), Some(1))),
            Route::Refuse(Refused::NotPassedThrough)
        );
        // A COMMAND_LONG to component 2 when COMMAND_LONG is listed.
        p.pass_through = vec![COMMAND_LONG];
        assert_eq!(
            route(&p, &msg(COMMAND_LONG, Some(1), Some(2))),
            Route::Forward
        );
        // ... but to component 1 it is still the service's.
        assert_eq!(
            route(&p, &msg(COMMAND_LONG, Some(1), Some(1))),
            Route::Service
        );
        // SETUP_SIGNING is never passed on.
        p.pass_through = vec![SETUP_SIGNING];
        assert_eq!(
            route(&p, &msg(SETUP_SIGNING, Some(1), Some(1))),
            Route::Refuse(Refused::SetupSigning)
        );
    }

    #[test]
    fn reads_go_on_unknown_ids_and_other_systems_are_dropped() {
        let p = policy();
        assert_eq!(
            route(&p, &msg(PARAM_REQUEST_LIST, Some(1), Some(2))),
            Route::Forward
        );
        assert_eq!(
            route(&p, &msg(PARAM_REQUEST_LIST, Some(1), Some(0))),
            Route::Service
        );
        assert_eq!(route(&p, &msg(111, None, None)), Route::Forward);
        let mut unknown = msg(60_000, None, None);
        unknown.known_id = false;
        unknown.parsed = false;
        assert_eq!(route(&p, &unknown), Route::Drop(Dropped::UnknownId));
        assert_eq!(
            route(&p, &msg(COMMAND_LONG, Some(7), Some(1))),
            Route::Drop(Dropped::OtherSystem)
        );
        // A known id that did not parse: a raw command to us is the
        // service's (it answers UNSUPPORTED), anything else is not passed on.
        let mut raw = msg(COMMAND_LONG, Some(1), Some(1));
        raw.parsed = false;
        assert_eq!(route(&p, &raw), Route::Service);
        raw.target_component = Some(2);
        assert_eq!(route(&p, &raw), Route::Refuse(Refused::NotPassedThrough));
        let mut raw = msg(84, None, None);
        raw.parsed = false;
        assert_eq!(route(&p, &raw), Route::Refuse(Refused::NotPassedThrough));
        let mut raw = msg(111, None, None);
        raw.parsed = false;
        assert_eq!(route(&p, &raw), Route::Drop(Dropped::Unparseable));
    }

    #[test]
    fn only_listed_senders_command() {
        let mut p = policy();
        p.commanders = vec![255];
        assert_eq!(
            route(&p, &msg(COMMAND_LONG, Some(1), Some(1))),
            Route::Service
        );
        let mut other = msg(COMMAND_LONG, Some(1), Some(1));
        other.sender = 200;
        assert_eq!(route(&p, &other), Route::Refuse(Refused::SenderNotAllowed));
        for id in [MISSION_COUNT, PARAM_SET, MISSION_CLEAR_ALL, SET_MODE, 84] {
            other.msg_id = id;
            assert_eq!(
                route(&p, &other),
                Route::Refuse(Refused::SenderNotAllowed),
                "{id}"
            );
        }
        // Reads are still answered; its heartbeat is not a GCS heartbeat.
        other.msg_id = PARAM_REQUEST_LIST;
        assert_eq!(route(&p, &other), Route::Service);
        other.msg_id = MISSION_REQUEST_LIST;
        assert_eq!(route(&p, &other), Route::Service);
        other.msg_id = HEARTBEAT;
        other.target_system = None;
        other.target_component = None;
        assert_eq!(route(&p, &other), Route::Drop(Dropped::NotCommander));
    }

    #[test]
    fn a_refusal_is_told_once_per_sender_and_message_however_often_it_is_retried() {
        let mut n = RefusalNotices::default();
        let t = Duration::from_millis;
        assert!(n.tell(t(0), (255, 190), 110));
        // MAVProxy's FTP retries, every 2 s, and a flood: told once.
        for k in 1..=20 {
            assert!(!n.tell(t(k * 2000), (255, 190), 110), "retry {k}");
        }
        assert!(!n.tell(t(40_001), (255, 190), 110));
        // Another message, another sender: each told once too.
        assert!(n.tell(t(500), (255, 190), 84));
        assert!(!n.tell(t(600), (255, 190), 84));
        assert!(n.tell(t(500), (254, 190), 110));
        // Quiet for 30 s: a new session, told again.
        assert!(n.tell(t(70_001), (255, 190), 110));
        assert!(!n.tell(t(70_002), (255, 190), 110));
        assert_eq!(n.refused, 27);
        // Bounded however many senders there are.
        for s in 0..=255u8 {
            for id in 0..10 {
                n.tell(t(80_000), (s, 1), id);
            }
        }
        assert!(n.last.len() <= NOTICES_MAX);
    }

    #[test]
    fn list_parameters_keep_whole_ids_in_range() {
        assert_eq!(
            list_param(&[0.0, 255.0, f32::NAN, 3.5, -1.0, 300.0], 255.0),
            vec![255]
        );
    }
}
