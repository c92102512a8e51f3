//! Missions: what the ground station asks the vehicle to fly.
//!
//! Two layers, as PX4's mission module keeps them:
//! - [`MissionItem`]: an item exactly as it came (from a file or over the
//!   MAVLink mission protocol); a download returns these unchanged.
//! - [`Mission`]: the interpreted mission: home, take-off, the legs the
//!   planner flies (with their corridors, durations and arm lengths), and
//!   how it ends. Built by [`Mission::from_items`], which validates every
//!   item and names the one it refuses.
//!
//! Morphing items use MAVLink's user command range (INTERFACES.md §3) and
//! apply to the next leg.
//!
//! # Files
//! [`load_mission_file`] reads QGC `.plan` ([`plan`]) and `QGC WPL 110`
//! ([`wpl`]) files into the item list that would travel over MAVLink:
//! home (a `.plan`'s `plannedHomePosition`, a `.waypoints` file's line 0)
//! is item 0, a NAV_WAYPOINT in MAV_FRAME_GLOBAL, so both formats of one
//! scenario give identical items. [`save_mission_file`] writes either.
//! [`wire`] converts items to and from MISSION_ITEM_INT / MISSION_ITEM.
//!
//! # Interpretation ([`Mission::from_items`])
//! - Home: item 0 if it is a home item ([`is_home_item`]), else the home
//!   given ([`Mission::from_items_with_home`]), else
//!   [`GeoPoint::DEFAULT_HOME`]. Global frames (0, 3, 5, 6) are projected
//!   to local NED about it with PX4's projection ([`geo`]). Shipped files
//!   are global ([`globalize`] says why); MAV_FRAME_LOCAL_NED still works.
//! - DO_JUMP is unrolled first ([`jump`]): the items are read in the order
//!   they are flown, bounded; a leg's `item` may then repeat.
//! - NAV_TAKEOFF must come before any waypoint; the plan starts above the
//!   take-off point at its altitude. In MAV_FRAME_LOCAL_NED its z is NED
//!   down like every other item's (z = −1 → 1 m up); in global frames it is
//!   the altitude (relative or AMSL). Without a take-off `start` is home
//!   on the ground until [`Mission::starting_at`] gives the vehicle's hover.
//!   A take-off alone is a mission: take off, hover, its ending.
//! - NAV_WAYPOINT / NAV_LOITER_TIME: a leg to the point, resting param1 s
//!   there. Unset coordinates mean "where the vehicle is" (NaN x/y; in
//!   global frames lat = lon = 0, and an altitude of 0 keeps the last
//!   one, ArduPilot's convention): a point equal to the last makes a rest
//!   there instead of a leg (right after the take-off: `start_hold`).
//! - NAV_LAND ends the plan above the last waypoint, or flies a leg to the
//!   point above its own position if it gives one (x/y not NaN; in global
//!   frames not 0/0). RTL ends it where it is; the commander flies both.
//! - DO_CHANGE_SPEED limits the legs after it (refused above the vehicle's
//!   speed). CONDITION_YAW, DO_SET_SERVO, DO_SET_ACTUATOR are accepted with
//!   a [`MissionWarning`]: nothing here acts on them.
//! - Positional commands (16, 19, 21, 22) take frames 0, 1, 3, 5, 6; the
//!   others ignore the frame (QGC writes them in MAV_FRAME_MISSION, 2).
//! - `autocontinue` = 0 is carried but not acted on: the mission flies on.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub mod error;
pub mod geo;
pub mod globalize;
mod interpret;
pub mod jump;
pub mod plan;
pub mod wire;
pub mod wpl;

#[cfg(test)]
mod tests;

pub use error::{MissionError, MissionErrorKind};
pub use geo::LocalProjection;
pub use globalize::to_global;
pub use interpret::{MissionLimits, MAX_CORRIDOR_SAMPLES, MAX_RANGE};
pub use plan::{parse_plan, write_plan};
pub use wire::{MissionItemFloat, MissionItemInt};
pub use wpl::{parse_waypoints, write_waypoints};

/// MAV_CMD values this module understands.
pub mod cmd {
    pub const NAV_WAYPOINT: u16 = 16;
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    pub const NAV_LAND: u16 = 21;
    pub const NAV_TAKEOFF: u16 = 22;
    /// Hover param1 s at its point: a rest point of the plan.
    pub const NAV_LOITER_TIME: u16 = 19;
    /// Accepted with a warning: the plan keeps heading 0.
    pub const CONDITION_YAW: u16 = 115;
    /// Unrolled: param1 target item, param2 repeats (bounded).
    pub const DO_JUMP: u16 = 177;
    pub const DO_CHANGE_SPEED: u16 = 178;
    /// Accepted with a warning: the MPC drives every output.
    pub const DO_SET_SERVO: u16 = 183;
    /// Accepted with a warning, as DO_SET_SERVO.
    pub const DO_SET_ACTUATOR: u16 = 187;
    /// Corridor on the next leg: p1 δ (m), p2 D (m, 0 = δ), p3 samples h (0 = auto).
    pub const CORRIDOR: u16 = 31010;
    /// Duration of the next leg: p1 seconds (0 = automatic).
    pub const LEG_DURATION: u16 = 31011;
    /// Arm length required at the next waypoint: p1 m (NaN or 0 = free).
    pub const ARM_LENGTH: u16 = 31012;
}

/// MAV_FRAME values this module understands.
pub mod frame {
    pub const GLOBAL: u8 = 0;
    pub const LOCAL_NED: u8 = 1;
    /// Not a coordinate frame: a command whose x/y/z are not a position
    /// (QGC writes DO commands so). Accepted for non-positional commands.
    pub const MISSION: u8 = 2;
    pub const GLOBAL_RELATIVE_ALT: u8 = 3;
    pub const GLOBAL_INT: u8 = 5;
    pub const GLOBAL_RELATIVE_ALT_INT: u8 = 6;
}

/// One mission item as it came. For global frames `x`/`y` are latitude and
/// longitude in degrees and `z` the altitude in metres (AMSL for frames 0/5,
/// above home for 3/6); for `LOCAL_NED` they are north, east, down in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MissionItem {
    pub seq: u16,
    pub frame: u8,
    pub command: u16,
    pub current: bool,
    pub autocontinue: bool,
    pub params: [f64; 4],
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// A geodetic point: degrees and metres AMSL.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoPoint {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
}

impl GeoPoint {
    /// The SITL's default home, PX4 SITL's (INTERFACES.md §1).
    pub const DEFAULT_HOME: GeoPoint = GeoPoint {
        lat: 47.397742,
        lon: 8.545594,
        alt: 488.0,
    };
}

/// A corridor on one leg (seed §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Corridor {
    /// δ: centreline to the safety boundary, m. The plan keeps
    /// |lateral offset| + l ≤ δ on every axis at every instant of the leg.
    pub half_width: f64,
    /// D: the physical half-width, m, for clearance reports (D − |offset| − l).
    pub physical_half_width: f64,
    /// h sample points of the paper's method; 0 = automatic. The guarantee
    /// holds between samples either way.
    pub samples: u32,
}

/// One leg: from the previous navigation point to `to`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leg {
    /// `seq` of the NAV_WAYPOINT item that ends this leg.
    pub item: u16,
    /// End point, local NED about home, m.
    pub to: Vector3<f64>,
    /// Hold time at `to`, s (param1).
    pub hold: f64,
    /// Heading at `to`, rad, if given (param4).
    pub yaw: Option<f64>,
    pub corridor: Option<Corridor>,
    /// Fixed duration, s; `None` = automatic allocation.
    pub duration: Option<f64>,
    /// Arm length required at `to`, m; `None` = free.
    pub arm_at_end: Option<f64>,
    /// Cruise speed limit in force on this leg (DO_CHANGE_SPEED), m/s.
    pub speed: Option<f64>,
}

impl Leg {
    /// A plain leg to `to`: no hold, yaw, corridor, fixed duration or arm
    /// length; `speed` the DO_CHANGE_SPEED in force.
    pub fn straight(item: u16, to: Vector3<f64>, speed: Option<f64>) -> Leg {
        Leg {
            item,
            to,
            hold: 0.0,
            yaw: None,
            corridor: None,
            duration: None,
            arm_at_end: None,
            speed,
        }
    }
}

/// How the mission ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Ending {
    /// Hover at the last waypoint.
    Hover,
    /// NAV_LAND below the last waypoint (or at its own position).
    Land { item: u16 },
    /// NAV_RETURN_TO_LAUNCH.
    ReturnToLaunch { item: u16 },
}

/// A validated, interpreted mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    /// Home: the origin of local NED.
    pub home: GeoPoint,
    /// Take-off: item seq and altitude above home (m, positive up), if any.
    pub takeoff: Option<(u16, f64)>,
    /// Where the plan starts (hover, NED): the take-off point, or the
    /// vehicle's position when the mission has no take-off.
    pub start: Vector3<f64>,
    /// Hover at `start` before the first leg, s (a NAV_LOITER_TIME, or a
    /// waypoint with its position unset, right after the take-off). Flown
    /// by the commander, like the take-off: the plan starts after it.
    #[serde(default)]
    pub start_hold: f64,
    /// Legs in the order flown (DO_JUMPs unrolled: a leg's `item` may
    /// repeat). Empty for a take-off-only mission.
    pub legs: Vec<Leg>,
    pub ending: Ending,
    /// The items as they came, home item included.
    pub items: Vec<MissionItem>,
    /// Items accepted that do nothing on this vehicle, and why.
    #[serde(default)]
    pub warnings: Vec<MissionWarning>,
}

/// An item accepted but not acted on (e.g. DO_SET_SERVO): said to the
/// ground station as a STATUSTEXT warning with the upload's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionWarning {
    pub item: u16,
    pub command: u16,
    pub why: String,
}

impl std::fmt::Display for MissionWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "item {}: {}", self.item, self.why)
    }
}

/// Is this item a home item: item 0 NAV_WAYPOINT in MAV_FRAME_GLOBAL
/// (INTERFACES.md §3)? Only meaningful for item 0.
pub fn is_home_item(item: &MissionItem) -> bool {
    item.seq == 0 && item.command == cmd::NAV_WAYPOINT && item.frame == frame::GLOBAL
}

/// The home item for `home`, as QGC and MAVProxy write it (current = 1).
pub fn home_item(home: GeoPoint) -> MissionItem {
    MissionItem {
        seq: 0,
        frame: frame::GLOBAL,
        command: cmd::NAV_WAYPOINT,
        current: true,
        autocontinue: true,
        params: [0.0; 4],
        x: home.lat,
        y: home.lon,
        z: home.alt,
    }
}

/// `items` with a home item 0: unchanged if they have one, else `home`
/// prepended and the rest renumbered from 1 (only the home item is then
/// `current`).
pub fn with_home_item(items: &[MissionItem], home: GeoPoint) -> Vec<MissionItem> {
    if items.first().is_some_and(is_home_item) {
        return items.to_vec();
    }
    let mut out = Vec::with_capacity(items.len() + 1);
    out.push(home_item(home));
    out.extend(items.iter().enumerate().map(|(i, it)| MissionItem {
        seq: u16::try_from(i + 1).unwrap_or(u16::MAX),
        current: false,
        ..*it
    }));
    out
}

/// The home an item list carries in item 0, if it does.
pub fn home_of(items: &[MissionItem]) -> Option<GeoPoint> {
    items
        .first()
        .filter(|it| is_home_item(it))
        .map(|it| GeoPoint {
            lat: it.x,
            lon: it.y,
            alt: it.z,
        })
}

/// The paper scenario, `mission/paper_corridor.plan`, built in: what
/// `morphlink demo` flies when no `--mission` is given, from any directory.
pub const PAPER_CORRIDOR_PLAN: &str = include_str!("../../mission/paper_corridor.plan");

/// The name the built-in paper mission goes by in messages and reports.
pub const PAPER_CORRIDOR_NAME: &str = "mission/paper_corridor.plan (built in)";

/// The items of the built-in paper mission ([`PAPER_CORRIDOR_PLAN`]).
pub fn paper_corridor() -> Vec<MissionItem> {
    parse_plan(PAPER_CORRIDOR_PLAN).expect("the built-in paper mission parses (tested)")
}

/// Mission file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileFormat {
    /// QGroundControl `.plan` (JSON).
    Plan,
    /// `QGC WPL 110` text (`.waypoints`).
    Waypoints,
}

impl FileFormat {
    /// By extension: `.plan`; `.waypoints`, `.txt`, `.mission` (MAVProxy's
    /// names for WPL files). `None` for anything else.
    pub fn from_path(path: &Path) -> Option<FileFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "plan" => Some(FileFormat::Plan),
            "waypoints" | "txt" | "mission" => Some(FileFormat::Waypoints),
            _ => None,
        }
    }

    /// By content: JSON object → plan, `QGC WPL` header → waypoints.
    pub fn sniff(text: &str) -> Option<FileFormat> {
        let t = text.trim_start_matches('\u{feff}').trim_start();
        if t.starts_with('{') {
            Some(FileFormat::Plan)
        } else if t.starts_with("QGC WPL") {
            Some(FileFormat::Waypoints)
        } else {
            None
        }
    }
}

/// Parse mission file text in `format`.
pub fn parse_mission(text: &str, format: FileFormat) -> Result<Vec<MissionItem>, MissionError> {
    match format {
        FileFormat::Plan => parse_plan(text),
        FileFormat::Waypoints => parse_waypoints(text),
    }
}

/// Read a `.plan` or `QGC WPL 110` file (chosen by extension, else by
/// content). Home, when the file gives one, is item 0.
pub fn load_mission_file(path: &Path) -> Result<Vec<MissionItem>, MissionError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        MissionError::new(
            None,
            MissionErrorKind::Io {
                path: path.display().to_string(),
                message: e.to_string(),
            },
        )
    })?;
    let format = FileFormat::from_path(path)
        .or_else(|| FileFormat::sniff(&text))
        .ok_or_else(|| {
            MissionError::format(
                None,
                format!("{}: not a .plan or QGC WPL 110 file", path.display()),
            )
        })?;
    parse_mission(&text, format)
}

/// Write items to `path` in the format its extension names (`.plan`, else
/// `QGC WPL 110`).
pub fn save_mission_file(path: &Path, items: &[MissionItem]) -> Result<(), MissionError> {
    let text = match FileFormat::from_path(path) {
        Some(FileFormat::Plan) => write_plan(items),
        _ => write_waypoints(items),
    };
    std::fs::write(path, text).map_err(|e| {
        MissionError::new(
            None,
            MissionErrorKind::Io {
                path: path.display().to_string(),
                message: e.to_string(),
            },
        )
    })
}

impl Mission {
    /// Load, interpret and validate a mission file.
    pub fn load(path: &Path, limits: &MissionLimits) -> Result<Mission, MissionError> {
        Mission::from_items(&load_mission_file(path)?, limits)
    }

    /// The mission flown from `start` (NED) instead: for a mission without
    /// take-off, whose `start` defaults to home on the ground, the service
    /// gives the vehicle's hover position. Refused if that makes the first
    /// leg zero-length.
    pub fn starting_at(mut self, start: Vector3<f64>) -> Result<Mission, MissionError> {
        if let Some(first) = self.legs.first() {
            if (first.to - start).norm() < 1e-3 {
                return Err(MissionError::at(
                    first.item,
                    MissionErrorKind::ZeroLengthLeg,
                ));
            }
        }
        self.start = start;
        Ok(self)
    }

    /// Number of legs the planner flies.
    pub fn leg_count(&self) -> usize {
        self.legs.len()
    }

    /// The points the plan passes through, NED: `start`, then each leg's end.
    pub fn points(&self) -> Vec<Vector3<f64>> {
        std::iter::once(self.start)
            .chain(self.legs.iter().map(|l| l.to))
            .collect()
    }
}
