//! COMMAND_LONG / COMMAND_INT retry de-duplication and parameter checks.
//!
//! Senders repeat a command until they see its COMMAND_ACK, raising
//! COMMAND_LONG's `confirmation` on each retry. Acting twice on a retry
//! (taking off twice, restarting a mission) is a bug, so the last executed
//! command of each sender is remembered with its ACK: a retry gets the
//! same ACK again without being acted on. The same datagram twice (same
//! confirmation and MAVLink sequence number: a duplicate on the network,
//! or a replay) within [`DUPLICATE_WINDOW`] is a retry too; the same
//! command sent again by the ground station has a new sequence number and
//! is a new command. COMMAND_INT has no
//! `confirmation`; an identical COMMAND_INT from the same sender within
//! the retry window counts as a retry.
//!
//! [`ParamRule`]s say what each parameter a command reads may hold, so a
//! NaN, an infinity or a value out of range is refused with its reason
//! before anything acts on it (a NaN cast to an integer is 0, a real
//! command).

use std::collections::HashMap;
use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavMessage, COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA,
};
use mavlink::MavHeader;

use super::Remote;
use morphlink_wire::payload::{CommandAckView, CommandView};

/// MAV_RESULT_UNSUPPORTED.
pub const RESULT_UNSUPPORTED: u8 = 3;

/// A COMMAND_LONG / COMMAND_INT the dialect could not parse (an unknown
/// MAV_CMD): enough of it to answer (the wire layer's view of it).
pub type RawCommand = CommandView;

/// A COMMAND_ACK frame for a command id the dialect cannot name (so
/// `MavMessage::COMMAND_ACK` cannot carry it): every command gets an ACK,
/// unknown ones MAV_RESULT_UNSUPPORTED. `header` is ours, with the link's
/// sequence number.
pub fn raw_command_ack(header: MavHeader, command: u16, result: u8, to: Remote) -> Vec<u8> {
    CommandAckView {
        command,
        result,
        target_system: to.system_id,
        target_component: to.component_id,
    }
    .frame(header)
}

/// An identical COMMAND_LONG (same confirmation and sequence number)
/// within this long of the original is the same datagram again, not a new
/// request.
pub const DUPLICATE_WINDOW: Duration = Duration::from_secs(2);

/// A COMMAND_LONG with its seven parameters (param1 = `p[0]` …) to
/// `target` (system, component): the one builder the service, the demo's
/// ground station, the tests and the benches share.
pub fn command_long(
    command: MavCmd,
    p: [f32; 7],
    target: (u8, u8),
    confirmation: u8,
) -> MavMessage {
    let [param1, param2, param3, param4, param5, param6, param7] = p;
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        param2,
        param3,
        param4,
        param5,
        param6,
        param7,
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation,
    })
}

/// What a command parameter may hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamRule {
    /// Any finite value.
    Finite,
    /// A finite value in `[min, max]`.
    Range(f32, f32),
    /// A whole number in `[min, max]`.
    Integer(f32, f32),
    /// NaN (unset, "use the default") or a value in `[min, max]`.
    UnsetOr(f32, f32),
    /// Exactly one of these values.
    OneOf(&'static [f32]),
}

impl ParamRule {
    /// Why `v` breaks the rule, if it does.
    pub fn check(self, v: f32) -> Result<(), String> {
        let in_range = |lo: f32, hi: f32| v >= lo && v <= hi;
        let ok = match self {
            ParamRule::Finite => v.is_finite(),
            ParamRule::Range(lo, hi) => v.is_finite() && in_range(lo, hi),
            ParamRule::Integer(lo, hi) => v.is_finite() && v.fract() == 0.0 && in_range(lo, hi),
            ParamRule::UnsetOr(lo, hi) => v.is_nan() || (v.is_finite() && in_range(lo, hi)),
            ParamRule::OneOf(set) => set.contains(&v),
        };
        if ok {
            return Ok(());
        }
        Err(match self {
            _ if v.is_nan() => "NaN".to_string(),
            _ if v.is_infinite() => format!("{v} (not finite)"),
            ParamRule::Finite => unreachable!("finite values pass"),
            ParamRule::Range(lo, hi) | ParamRule::UnsetOr(lo, hi) => {
                format!("{v} outside [{lo}, {hi}]")
            }
            ParamRule::Integer(lo, hi) if v.fract() != 0.0 => {
                format!("{v} is not a whole number in [{lo}, {hi}]")
            }
            ParamRule::Integer(lo, hi) => format!("{v} outside [{lo}, {hi}]"),
            ParamRule::OneOf(set) => format!("{v} is not one of {set:?}"),
        })
    }
}

/// Check the parameters (param1 = index 0 … param7 = index 6) a command
/// reads; the first broken rule is the reason, e.g. `param7 (altitude):
/// NaN`.
pub fn check_params(rules: &[(usize, &str, ParamRule)], p: &[f32; 7]) -> Result<(), String> {
    for (i, what, rule) in rules {
        let v = p.get(*i).copied().unwrap_or(f32::NAN);
        rule.check(v)
            .map_err(|why| format!("param{} ({what}): {why}", i + 1))?;
    }
    Ok(())
}

/// What a command is, for comparing a retry with the original.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CommandKey {
    pub command: u16,
    /// Bit patterns of the parameters (so NaN compares equal to NaN), plus
    /// the frame for COMMAND_INT.
    params: [u32; 7],
    frame: u8,
    int: bool,
}

impl CommandKey {
    pub fn of_long(c: &COMMAND_LONG_DATA) -> Self {
        Self {
            command: c.command as u16,
            params: [
                c.param1.to_bits(),
                c.param2.to_bits(),
                c.param3.to_bits(),
                c.param4.to_bits(),
                c.param5.to_bits(),
                c.param6.to_bits(),
                c.param7.to_bits(),
            ],
            frame: 0,
            int: false,
        }
    }

    pub fn of_int(c: &COMMAND_INT_DATA) -> Self {
        Self {
            command: c.command as u16,
            params: [
                c.param1.to_bits(),
                c.param2.to_bits(),
                c.param3.to_bits(),
                c.param4.to_bits(),
                c.x as u32,
                c.y as u32,
                c.z.to_bits(),
            ],
            frame: c.frame as u8,
            int: true,
        }
    }
}

/// What to do with a command.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandCheck {
    /// New: act on it, then [`CommandDedup::record`] its ACK.
    Execute,
    /// A retry of the command already executed: send this ACK again.
    Repeat(COMMAND_ACK_DATA),
    /// A retry of a command still being executed (no ACK recorded yet):
    /// do nothing now.
    InProgress,
}

#[derive(Debug, Clone)]
struct Last {
    key: CommandKey,
    /// The frame's MAVLink sequence number.
    seq: u8,
    confirmation: u8,
    at: Duration,
    ack: Option<COMMAND_ACK_DATA>,
}

/// The last command of each sender.
#[derive(Debug, Clone)]
pub struct CommandDedup {
    window: Duration,
    last: HashMap<Remote, Last>,
}

impl Default for CommandDedup {
    /// MAVSDK and QGC retry within about a second, three to five times.
    fn default() -> Self {
        Self::new(Duration::from_secs(5))
    }
}

impl CommandDedup {
    /// `window`: how long after the original a repeat still counts as a
    /// retry.
    pub fn new(window: Duration) -> Self {
        Self {
            window,
            last: HashMap::new(),
        }
    }

    /// Classify a COMMAND_LONG. A retry has the same command and
    /// parameters and a higher `confirmation` than the one executed (within
    /// the retry window), or the same `confirmation` and frame sequence
    /// number `seq` within [`DUPLICATE_WINDOW`] (the datagram again).
    pub fn check_long(
        &mut self,
        now: Duration,
        from: Remote,
        seq: u8,
        c: &COMMAND_LONG_DATA,
    ) -> CommandCheck {
        let key = CommandKey::of_long(c);
        let retry = self.last.get(&from).is_some_and(|l| {
            let age = now.saturating_sub(l.at);
            l.key == key
                && ((c.confirmation == l.confirmation && seq == l.seq && age <= DUPLICATE_WINDOW)
                    || (c.confirmation > l.confirmation && age <= self.window))
        });
        self.classify(now, from, key, seq, c.confirmation, retry)
    }

    /// Classify a COMMAND_INT (no `confirmation`: an identical command
    /// within the window is a retry).
    pub fn check_int(&mut self, now: Duration, from: Remote, c: &COMMAND_INT_DATA) -> CommandCheck {
        let key = CommandKey::of_int(c);
        let retry = self
            .last
            .get(&from)
            .is_some_and(|l| l.key == key && now.saturating_sub(l.at) <= self.window);
        self.classify(now, from, key, 0, 0, retry)
    }

    fn classify(
        &mut self,
        now: Duration,
        from: Remote,
        key: CommandKey,
        seq: u8,
        confirmation: u8,
        retry: bool,
    ) -> CommandCheck {
        if retry {
            let l = self.last.get_mut(&from).expect("checked above");
            l.confirmation = l.confirmation.max(confirmation);
            return match &l.ack {
                Some(a) => CommandCheck::Repeat(a.clone()),
                None => CommandCheck::InProgress,
            };
        }
        self.last.insert(
            from,
            Last {
                key,
                seq,
                confirmation,
                at: now,
                ack: None,
            },
        );
        CommandCheck::Execute
    }

    /// Remember the ACK sent for the command `from` last had executed.
    pub fn record(&mut self, from: Remote, ack: COMMAND_ACK_DATA) {
        if let Some(l) = self.last.get_mut(&from) {
            if l.key.command == ack.command as u16 {
                l.ack = Some(ack);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{LinkId, PeerId};
    use mavlink::dialects::common::{MavCmd, MavFrame, MavResult};

    fn gcs(n: u32) -> Remote {
        Remote {
            peer: PeerId {
                link: LinkId(0),
                index: n,
            },
            system_id: 255,
            component_id: 190,
        }
    }

    fn takeoff(confirmation: u8, alt: f32) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            param7: alt,
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            target_system: 1,
            target_component: 1,
            confirmation,
            ..Default::default()
        }
    }

    fn ack(result: MavResult) -> COMMAND_ACK_DATA {
        COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            result,
            target_system: 255,
            target_component: 190,
            ..Default::default()
        }
    }

    #[test]
    fn retries_with_rising_confirmation_are_answered_not_executed() {
        let mut d = CommandDedup::default();
        let g = gcs(0);
        let t = Duration::from_millis;
        assert_eq!(
            d.check_long(t(0), g, 0, &takeoff(0, 5.0)),
            CommandCheck::Execute
        );
        // A retry before the ACK is recorded: in progress, not executed.
        assert_eq!(
            d.check_long(t(100), g, 0, &takeoff(1, 5.0)),
            CommandCheck::InProgress
        );
        d.record(g, ack(MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(
            d.check_long(t(200), g, 0, &takeoff(2, 5.0)),
            CommandCheck::Repeat(ack(MavResult::MAV_RESULT_ACCEPTED))
        );
        // Confirmation 0 in a new frame is a fresh command (the user
        // asked again), even with the same parameters.
        assert_eq!(
            d.check_long(t(300), g, 1, &takeoff(0, 5.0)),
            CommandCheck::Execute
        );
        d.record(g, ack(MavResult::MAV_RESULT_ACCEPTED));
        // That frame again (same sequence number and confirmation) within
        // the duplicate window: the same ACK, not a second take-off ...
        assert_eq!(
            d.check_long(t(350), g, 1, &takeoff(0, 5.0)),
            CommandCheck::Repeat(ack(MavResult::MAV_RESULT_ACCEPTED))
        );
        // ... and after it, a command again.
        assert_eq!(
            d.check_long(t(300) + DUPLICATE_WINDOW + t(1), g, 1, &takeoff(0, 5.0)),
            CommandCheck::Execute
        );
        // Different parameters: a new command.
        let t = |ms| Duration::from_millis(ms) + DUPLICATE_WINDOW;
        d.record(g, ack(MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(
            d.check_long(t(400), g, 0, &takeoff(1, 8.0)),
            CommandCheck::Execute
        );
        // Another sender with the same command is independent.
        assert_eq!(
            d.check_long(t(400), gcs(1), 0, &takeoff(1, 8.0)),
            CommandCheck::Execute
        );
    }

    #[test]
    fn unknown_commands_get_an_unsupported_ack() {
        use mavlink::MavlinkVersion;
        use morphlink_wire::frame::{crc_extra, encode_v2_raw, parse_datagram, Parsed};
        use morphlink_wire::payload::{COMMAND_ACK_ID, COMMAND_LONG_ID};
        // COMMAND_LONG for MAV_CMD 60001, unknown to the dialect.
        let mut payload = vec![0u8; 33];
        payload[28..30].copy_from_slice(&60001u16.to_le_bytes());
        payload[30] = 1;
        payload[31] = 0;
        let frame = encode_v2_raw(
            MavHeader::default(),
            COMMAND_LONG_ID,
            crc_extra(COMMAND_LONG_ID),
            &payload,
        );
        let Parsed::Frame(f) = parse_datagram(&frame).remove(0) else {
            panic!()
        };
        let raw = f.msg.unwrap_err();
        let cmd = RawCommand::of(&raw).unwrap();
        assert_eq!(
            cmd,
            RawCommand {
                command: 60001,
                target_system: 1,
                target_component: 0
            }
        );
        let ack = raw_command_ack(
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 4,
            },
            cmd.command,
            RESULT_UNSUPPORTED,
            gcs(0),
        );
        let Parsed::Frame(a) = parse_datagram(&ack).remove(0) else {
            panic!("ACK frame must pass its own CRC")
        };
        assert_eq!(a.msg_id, COMMAND_ACK_ID);
        assert_eq!(a.version, MavlinkVersion::V2);
        let raw = a.msg.unwrap_err();
        assert_eq!(
            CommandAckView::from_payload(raw.msg_id, &raw.payload),
            Some(CommandAckView {
                command: 60001,
                result: RESULT_UNSUPPORTED,
                target_system: 255,
                target_component: 190
            })
        );
    }

    #[test]
    fn parameter_rules_name_the_parameter_and_the_reason() {
        let rules = [
            (0, "arm", ParamRule::OneOf(&[0.0, 1.0])),
            (6, "altitude", ParamRule::UnsetOr(0.0, 120.0)),
        ];
        let mut p = [0.0f32; 7];
        p[0] = 1.0;
        p[6] = f32::NAN;
        assert_eq!(check_params(&rules, &p), Ok(()));
        p[6] = 1e6;
        assert_eq!(
            check_params(&rules, &p).unwrap_err(),
            "param7 (altitude): 1000000 outside [0, 120]"
        );
        p[6] = f32::INFINITY;
        assert_eq!(
            check_params(&rules, &p).unwrap_err(),
            "param7 (altitude): inf (not finite)"
        );
        p[0] = f32::NAN;
        assert_eq!(check_params(&rules, &p).unwrap_err(), "param1 (arm): NaN");
        assert!(ParamRule::Integer(0.0, 10.0).check(2.5).is_err());
        assert!(ParamRule::Integer(0.0, 10.0).check(-0.0).is_ok());
        assert!(ParamRule::Finite.check(f32::NEG_INFINITY).is_err());
        assert!(ParamRule::Range(-1.0, 1.0).check(f32::NAN).is_err());
    }

    #[test]
    fn retry_after_the_window_executes() {
        let mut d = CommandDedup::new(Duration::from_secs(2));
        let g = gcs(0);
        d.check_long(Duration::ZERO, g, 0, &takeoff(0, 5.0));
        d.record(g, ack(MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(
            d.check_long(Duration::from_secs(3), g, 0, &takeoff(1, 5.0)),
            CommandCheck::Execute
        );
    }

    #[test]
    fn identical_command_int_within_the_window_is_a_retry() {
        let mut d = CommandDedup::new(Duration::from_secs(2));
        let g = gcs(0);
        let c = COMMAND_INT_DATA {
            x: 473_977_420,
            y: 85_455_940,
            z: 20.0,
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        assert_eq!(d.check_int(Duration::ZERO, g, &c), CommandCheck::Execute);
        d.record(g, ack(MavResult::MAV_RESULT_DENIED));
        assert_eq!(
            d.check_int(Duration::from_secs(1), g, &c),
            CommandCheck::Repeat(ack(MavResult::MAV_RESULT_DENIED))
        );
        let mut moved = c.clone();
        moved.x += 1;
        assert_eq!(
            d.check_int(Duration::from_secs(1), g, &moved),
            CommandCheck::Execute
        );
    }
}
