//! Why a mission file or a mission was refused.
//!
//! Every refusal names the item (`seq`) when there is one, maps to the
//! MAV_MISSION_RESULT code a MISSION_ACK carries, and has a text short enough
//! for a STATUSTEXT (50 characters, see [`MissionError::short`]).

use std::fmt;

/// MAV_MISSION_RESULT values used here (MAVLink common.xml).
pub mod mav_result {
    pub const ACCEPTED: u8 = 0;
    pub const ERROR: u8 = 1;
    pub const UNSUPPORTED_FRAME: u8 = 2;
    pub const UNSUPPORTED: u8 = 3;
    pub const NO_SPACE: u8 = 4;
    pub const INVALID: u8 = 5;
    /// INVALID_PARAM1; param n is `INVALID_PARAM1 + n - 1` (n = 1..=7).
    pub const INVALID_PARAM1: u8 = 6;
    pub const INVALID_SEQUENCE: u8 = 13;
}

/// The seven parameters of a mission item, named as MAVLink numbers them.
/// x/lat is param5, y/lon param6, z/alt param7.
pub type ParamIndex = u8;

fn param_name(p: ParamIndex) -> &'static str {
    match p {
        1 => "param1",
        2 => "param2",
        3 => "param3",
        4 => "param4",
        5 => "x",
        6 => "y",
        _ => "z",
    }
}

/// What is wrong. Values are kept so callers and tests can check them.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionErrorKind {
    /// The file could not be read or written.
    Io { path: String, message: String },
    /// The file is not a valid `.plan` / `QGC WPL 110` file.
    Format {
        line: Option<usize>,
        message: String,
    },
    /// More items than the vehicle stores.
    TooManyItems { count: usize, max: usize },
    /// No NAV_WAYPOINT to fly.
    NoWaypoints,
    /// `seq` does not match the item's position in the list.
    Sequence { expected: u16, got: u16 },
    /// A MAV_CMD this vehicle does not fly.
    UnsupportedCommand { command: u16 },
    /// A frame this command cannot be given in.
    UnsupportedFrame { command: u16, frame: u8 },
    /// NaN or infinity in a parameter the command uses.
    NotFinite { param: ParamIndex, value: f64 },
    /// Latitude or longitude outside its range (param 5 or 6).
    BadCoordinate { param: ParamIndex, value: f64 },
    /// A global coordinate that does not fit MISSION_ITEM_INT's i32.
    CoordinateOverflow { param: ParamIndex, value: f64 },
    /// Corridor half-width δ not wider than the shortest arm.
    CorridorTooNarrow { half_width: f64, arm_min: f64 },
    /// Physical half-width D below δ.
    PhysicalBelowCorridor { physical: f64, half_width: f64 },
    /// Corridor sample count h not a whole number in [0, MAX_CORRIDOR_SAMPLES].
    BadSamples { value: f64 },
    /// Leg duration below zero.
    NegativeDuration { value: f64 },
    /// Hold time below zero.
    NegativeHold { value: f64 },
    /// DO_CHANGE_SPEED to a speed ≤ 0 (other than −1 "no change").
    BadSpeed { value: f64 },
    /// DO_CHANGE_SPEED above what the vehicle can fly.
    SpeedAboveVehicle { value: f64, max: f64 },
    /// DO_JUMP to an item that is not a mission item (items `first..=last`).
    BadJumpTarget { target: f64, first: u16, last: u16 },
    /// DO_JUMP repeat count not a whole number ≥ 0.
    BadJumpRepeat { value: f64 },
    /// DO_JUMP with repeat −1: a mission that never ends cannot be planned.
    JumpForever,
    /// DO_JUMPs that unroll to more items than the vehicle stores.
    JumpTooLong { max: usize },
    /// Required arm length outside the vehicle's range.
    ArmOutOfRange { value: f64, min: f64, max: f64 },
    /// Required arm length at a corridor leg's end wider than the corridor.
    ArmExceedsCorridor { arm: f64, half_width: f64 },
    /// Take-off altitude not above home.
    TakeoffAltitude { altitude: f64 },
    /// A leg that starts where it ends.
    ZeroLengthLeg,
    /// First waypoint farther from home than allowed (PX4 `MIS_DIST_1WP`).
    FirstWaypointTooFar { distance: f64, max: f64 },
    /// A point farther from home than any mission may go.
    TooFarFromHome { distance: f64, max: f64 },
    /// A morphing item with no NAV_WAYPOINT after it to apply to.
    MorphingWithoutWaypoint { command: u16 },
    /// Two morphing items of the same kind for the same leg.
    DuplicateMorphing { command: u16 },
    /// A take-off after the first waypoint, or a second take-off.
    TakeoffOutOfOrder,
    /// An item after the mission's LAND / RTL.
    AfterEnding { ending_command: u16 },
}

/// A refused mission file or mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionError {
    /// `seq` of the item at fault, if one is.
    pub item: Option<u16>,
    pub kind: MissionErrorKind,
}

impl std::error::Error for MissionError {}

/// A number as a person would write it: up to 3 decimals, no trailing zeros
/// (items that travelled as f32 would otherwise print 0.07999999821).
pub(crate) fn num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let s = format!("{v:.3}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

fn command_name(command: u16) -> String {
    use super::cmd;
    match command {
        cmd::NAV_WAYPOINT => "waypoint".into(),
        cmd::NAV_RETURN_TO_LAUNCH => "RTL".into(),
        cmd::NAV_LAND => "LAND".into(),
        cmd::NAV_TAKEOFF => "takeoff".into(),
        cmd::DO_CHANGE_SPEED => "speed".into(),
        cmd::NAV_LOITER_TIME => "loiter".into(),
        cmd::CORRIDOR => "corridor".into(),
        cmd::LEG_DURATION => "leg duration".into(),
        cmd::ARM_LENGTH => "arm length".into(),
        other => format!("cmd {other}"),
    }
}

impl MissionError {
    pub fn new(item: Option<u16>, kind: MissionErrorKind) -> Self {
        MissionError { item, kind }
    }

    /// An error about item `seq`.
    pub fn at(seq: u16, kind: MissionErrorKind) -> Self {
        MissionError {
            item: Some(seq),
            kind,
        }
    }

    pub(crate) fn format(line: Option<usize>, message: impl Into<String>) -> Self {
        MissionError {
            item: None,
            kind: MissionErrorKind::Format {
                line,
                message: message.into(),
            },
        }
    }

    /// The MAV_MISSION_RESULT code for the MISSION_ACK that refuses this.
    pub fn mav_result(&self) -> u8 {
        use MissionErrorKind as K;
        let param = |p: ParamIndex| mav_result::INVALID_PARAM1 + p.clamp(1, 7) - 1;
        match &self.kind {
            K::Io { .. } | K::Format { .. } => mav_result::ERROR,
            K::TooManyItems { .. } | K::JumpTooLong { .. } => mav_result::NO_SPACE,
            K::JumpForever => mav_result::INVALID,
            K::BadJumpTarget { .. } => param(1),
            K::SpeedAboveVehicle { .. } | K::BadJumpRepeat { .. } => param(2),
            K::NoWaypoints
            | K::ZeroLengthLeg
            | K::FirstWaypointTooFar { .. }
            | K::TooFarFromHome { .. } => mav_result::INVALID,
            K::Sequence { .. }
            | K::MorphingWithoutWaypoint { .. }
            | K::DuplicateMorphing { .. }
            | K::TakeoffOutOfOrder
            | K::AfterEnding { .. } => mav_result::INVALID_SEQUENCE,
            K::UnsupportedCommand { .. } => mav_result::UNSUPPORTED,
            K::UnsupportedFrame { .. } => mav_result::UNSUPPORTED_FRAME,
            K::NotFinite { param: p, .. }
            | K::BadCoordinate { param: p, .. }
            | K::CoordinateOverflow { param: p, .. } => param(*p),
            K::CorridorTooNarrow { .. }
            | K::NegativeDuration { .. }
            | K::NegativeHold { .. }
            | K::ArmOutOfRange { .. }
            | K::ArmExceedsCorridor { .. } => param(1),
            K::PhysicalBelowCorridor { .. } | K::BadSpeed { .. } => param(2),
            K::BadSamples { .. } => param(3),
            K::TakeoffAltitude { .. } => param(7),
        }
    }

    /// The reason without the item prefix.
    pub fn reason(&self) -> String {
        use MissionErrorKind as K;
        match &self.kind {
            K::Io { path, message } => format!("{path}: {message}"),
            K::Format {
                line: Some(l),
                message,
            } => format!("line {l}: {message}"),
            K::Format {
                line: None,
                message,
            } => message.clone(),
            K::TooManyItems { count, max } => format!("{count} items > max {max}"),
            K::NoWaypoints => "mission has no waypoints".into(),
            K::Sequence { expected, got } => format!("seq {got}, expected {expected}"),
            K::UnsupportedCommand { command } => format!("command {command} unsupported"),
            K::UnsupportedFrame { command, frame } => {
                format!("frame {frame} unsupported for cmd {command}")
            }
            K::NotFinite { param, value } => format!("{} is {value}", param_name(*param)),
            K::BadCoordinate { param, value } => {
                let (what, lim) = if *param == 5 {
                    ("lat", 90)
                } else {
                    ("lon", 180)
                };
                format!("{what} {} outside +-{lim}", num(*value))
            }
            K::CoordinateOverflow { param, value } => {
                format!("{} {} too large for int", param_name(*param), num(*value))
            }
            K::CorridorTooNarrow {
                half_width,
                arm_min,
            } => format!(
                "corridor {} m <= min arm {} m",
                num(*half_width),
                num(*arm_min)
            ),
            K::PhysicalBelowCorridor {
                physical,
                half_width,
            } => format!("D {} m < corridor {} m", num(*physical), num(*half_width)),
            K::BadSamples { value } => format!("corridor samples {} invalid", num(*value)),
            K::NegativeDuration { value } => format!("leg duration {} s < 0", num(*value)),
            K::NegativeHold { value } => format!("hold {} s < 0", num(*value)),
            K::BadSpeed { value } => format!("speed {} m/s <= 0", num(*value)),
            K::SpeedAboveVehicle { value, max } => {
                format!("speed {} m/s > vehicle's {} m/s", num(*value), num(*max))
            }
            K::BadJumpTarget {
                target,
                first,
                last,
            } => {
                format!(
                    "DO_JUMP target {} not in items {first}..{last}",
                    num(*target)
                )
            }
            K::BadJumpRepeat { value } => format!("DO_JUMP repeat {} invalid", num(*value)),
            K::JumpForever => "DO_JUMP forever: a plan must end".into(),
            K::JumpTooLong { max } => format!("DO_JUMP unrolls past {max} items"),
            K::ArmOutOfRange { value, min, max } => format!(
                "arm {} m outside [{}, {}]",
                num(*value),
                num(*min),
                num(*max)
            ),
            K::ArmExceedsCorridor { arm, half_width } => {
                format!("arm {} m > corridor {} m", num(*arm), num(*half_width))
            }
            K::TakeoffAltitude { altitude } => {
                format!("takeoff alt {} m <= 0", num(*altitude))
            }
            K::ZeroLengthLeg => "zero-length leg".into(),
            K::FirstWaypointTooFar { distance, max } => {
                format!("1st wp {} m from home > {} m", num(*distance), num(*max))
            }
            K::TooFarFromHome { distance, max } => {
                format!("{} m from home > {} m", num(*distance), num(*max))
            }
            K::MorphingWithoutWaypoint { command } => {
                format!("{} not followed by waypoint", command_name(*command))
            }
            K::DuplicateMorphing { command } => {
                format!("2nd {} for the same leg", command_name(*command))
            }
            K::TakeoffOutOfOrder => "takeoff must come first, once".into(),
            K::AfterEnding { ending_command } => {
                format!("item after {}", command_name(*ending_command))
            }
        }
    }

    /// The text for a STATUSTEXT: the Display text cut to 50 bytes (the
    /// field's size) on a character boundary.
    pub fn short(&self) -> String {
        let mut s = self.to_string();
        if s.len() > 50 {
            let mut cut = 50;
            while !s.is_char_boundary(cut) {
                cut -= 1;
            }
            s.truncate(cut);
        }
        s
    }
}

impl fmt::Display for MissionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.item {
            Some(seq) => write!(f, "item {seq}: {}", self.reason()),
            None => write!(f, "{}", self.reason()),
        }
    }
}
