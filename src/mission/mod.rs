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

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// MAV_CMD values this module understands.
pub mod cmd {
    pub const NAV_WAYPOINT: u16 = 16;
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    pub const NAV_LAND: u16 = 21;
    pub const NAV_TAKEOFF: u16 = 22;
    pub const DO_CHANGE_SPEED: u16 = 178;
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
    pub legs: Vec<Leg>,
    pub ending: Ending,
    /// The items as they came, home item included.
    pub items: Vec<MissionItem>,
}
