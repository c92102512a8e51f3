//! Items → [`Mission`]: home, take-off, legs with their morphing
//! constraints, ending; every item checked, the first bad one named.

use super::error::{MissionError, MissionErrorKind as K};
use super::geo::LocalProjection;
use super::{cmd, frame, is_home_item, Corridor, Ending, GeoPoint, Leg, Mission, MissionItem};
use morphlink_vehicle::Vehicle;
use nalgebra::Vector3;

/// The most corridor sample points h an item may ask for (each adds
/// constraints to the QP; 1000 per leg is far beyond any useful number).
pub const MAX_CORRIDOR_SAMPLES: u32 = 1000;

/// Farthest any point of a mission may be from home, m: beyond this the
/// local projection's error against WGS-84 exceeds ~30 m and the numbers
/// stop meaning a flight a quadrotor can make.
pub const MAX_RANGE: f64 = 10_000.0;

/// Two points closer than this are "the same place", m.
const SAME_POINT: f64 = 1e-3;

/// What a mission may ask of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionLimits {
    /// Most items accepted, home item included.
    pub max_items: usize,
    /// Shortest and longest arm, m.
    pub arm_min: f64,
    pub arm_max: f64,
    /// Horizontal distance from home to the first waypoint, m (PX4's
    /// `MIS_DIST_1WP`).
    pub max_first_waypoint_distance: f64,
}

impl MissionLimits {
    pub const DEFAULT_MAX_ITEMS: usize = 1000;
    pub const DEFAULT_MAX_FIRST_WAYPOINT_DISTANCE: f64 = 1000.0;

    /// The vehicle's arm range with the default item and distance limits.
    pub fn for_vehicle(v: &Vehicle) -> Self {
        MissionLimits {
            max_items: Self::DEFAULT_MAX_ITEMS,
            arm_min: v.arm.min,
            arm_max: v.arm.max,
            max_first_waypoint_distance: Self::DEFAULT_MAX_FIRST_WAYPOINT_DISTANCE,
        }
    }
}

impl From<&Vehicle> for MissionLimits {
    fn from(v: &Vehicle) -> Self {
        Self::for_vehicle(v)
    }
}

impl Default for MissionLimits {
    /// The seed paper's vehicle.
    fn default() -> Self {
        Self::for_vehicle(&Vehicle::paper())
    }
}

/// A used parameter must be a real number. `param` is 1..=7 (5–7 = x, y, z).
fn finite(item: &MissionItem, param: u8) -> Result<f64, MissionError> {
    let value = match param {
        1..=4 => item.params[usize::from(param) - 1],
        5 => item.x,
        6 => item.y,
        _ => item.z,
    };
    if value.is_finite() {
        Ok(value)
    } else {
        Err(MissionError::at(item.seq, K::NotFinite { param, value }))
    }
}

/// A global position's latitude/longitude, checked.
fn lat_lon(item: &MissionItem) -> Result<(f64, f64), MissionError> {
    let lat = finite(item, 5)?;
    let lon = finite(item, 6)?;
    if lat.abs() > 90.0 {
        return Err(MissionError::at(
            item.seq,
            K::BadCoordinate {
                param: 5,
                value: lat,
            },
        ));
    }
    if lon.abs() > 180.0 {
        return Err(MissionError::at(
            item.seq,
            K::BadCoordinate {
                param: 6,
                value: lon,
            },
        ));
    }
    Ok((lat, lon))
}

fn is_position_frame(f: u8) -> bool {
    matches!(
        f,
        frame::GLOBAL
            | frame::LOCAL_NED
            | frame::GLOBAL_RELATIVE_ALT
            | frame::GLOBAL_INT
            | frame::GLOBAL_RELATIVE_ALT_INT
    )
}

fn require_position_frame(item: &MissionItem) -> Result<(), MissionError> {
    if is_position_frame(item.frame) {
        Ok(())
    } else {
        Err(MissionError::at(
            item.seq,
            K::UnsupportedFrame {
                command: item.command,
                frame: item.frame,
            },
        ))
    }
}

/// Down coordinate (NED) of an item's altitude, about home.
fn down(item: &MissionItem, home: &GeoPoint) -> Result<f64, MissionError> {
    let z = finite(item, 7)?;
    Ok(match item.frame {
        frame::LOCAL_NED => z,
        frame::GLOBAL | frame::GLOBAL_INT => -(z - home.alt),
        _ => -z, // relative-altitude frames
    })
}

/// An item's full position in local NED about home.
fn position(item: &MissionItem, proj: &LocalProjection) -> Result<Vector3<f64>, MissionError> {
    require_position_frame(item)?;
    let (n, e) = if item.frame == frame::LOCAL_NED {
        (finite(item, 5)?, finite(item, 6)?)
    } else {
        let (lat, lon) = lat_lon(item)?;
        proj.project(lat, lon)
    };
    Ok(Vector3::new(n, e, down(item, &proj.origin())?))
}

/// An item's horizontal position if it gives one: NaN x/y (and, in global
/// frames, lat = lon = 0, PX4's "unset") mean "where the vehicle is".
fn optional_horizontal(
    item: &MissionItem,
    proj: &LocalProjection,
) -> Result<Option<(f64, f64)>, MissionError> {
    require_position_frame(item)?;
    if item.x.is_nan() && item.y.is_nan() {
        return Ok(None);
    }
    if item.frame == frame::LOCAL_NED {
        return Ok(Some((finite(item, 5)?, finite(item, 6)?)));
    }
    if item.x == 0.0 && item.y == 0.0 {
        return Ok(None);
    }
    let (lat, lon) = lat_lon(item)?;
    Ok(Some(proj.project(lat, lon)))
}

/// A point of the plan, refused if absurdly far from home.
fn in_range(seq: u16, p: Vector3<f64>) -> Result<Vector3<f64>, MissionError> {
    let distance = p.norm();
    if distance > MAX_RANGE {
        return Err(MissionError::at(
            seq,
            K::TooFarFromHome {
                distance,
                max: MAX_RANGE,
            },
        ));
    }
    Ok(p)
}

/// Morphing constraints waiting for the next NAV_WAYPOINT.
#[derive(Default)]
struct Pending {
    corridor: Option<(u16, Corridor)>,
    duration: Option<(u16, Option<f64>)>,
    arm: Option<(u16, Option<f64>)>,
}

impl Pending {
    fn first(&self) -> Option<(u16, u16)> {
        let mut v: Vec<(u16, u16)> = Vec::new();
        if let Some((s, _)) = self.corridor {
            v.push((s, cmd::CORRIDOR));
        }
        if let Some((s, _)) = self.duration {
            v.push((s, cmd::LEG_DURATION));
        }
        if let Some((s, _)) = self.arm {
            v.push((s, cmd::ARM_LENGTH));
        }
        v.into_iter().min()
    }
}

fn corridor(item: &MissionItem, limits: &MissionLimits) -> Result<Corridor, MissionError> {
    let half_width = finite(item, 1)?;
    if half_width <= limits.arm_min {
        return Err(MissionError::at(
            item.seq,
            K::CorridorTooNarrow {
                half_width,
                arm_min: limits.arm_min,
            },
        ));
    }
    let d = finite(item, 2)?;
    let physical = if d == 0.0 { half_width } else { d };
    if physical < half_width {
        return Err(MissionError::at(
            item.seq,
            K::PhysicalBelowCorridor {
                physical,
                half_width,
            },
        ));
    }
    let h = finite(item, 3)?;
    if h < 0.0 || h.fract() != 0.0 || h > f64::from(MAX_CORRIDOR_SAMPLES) {
        return Err(MissionError::at(item.seq, K::BadSamples { value: h }));
    }
    Ok(Corridor {
        half_width,
        physical_half_width: physical,
        samples: h as u32,
    })
}

impl Mission {
    /// Interpret and validate items (as from a file or a MAVLink upload).
    /// Home: item 0 if it is a home item, else [`GeoPoint::DEFAULT_HOME`].
    pub fn from_items(
        items: &[MissionItem],
        limits: &MissionLimits,
    ) -> Result<Mission, MissionError> {
        Self::from_items_with_home(items, GeoPoint::DEFAULT_HOME, limits)
    }

    /// As [`Mission::from_items`], with `home` (e.g. the vehicle's) used
    /// when item 0 is not a home item.
    pub fn from_items_with_home(
        items: &[MissionItem],
        home: GeoPoint,
        limits: &MissionLimits,
    ) -> Result<Mission, MissionError> {
        if items.len() > limits.max_items {
            return Err(MissionError::new(
                None,
                K::TooManyItems {
                    count: items.len(),
                    max: limits.max_items,
                },
            ));
        }
        for (i, it) in items.iter().enumerate() {
            if usize::from(it.seq) != i {
                return Err(MissionError::at(
                    it.seq,
                    K::Sequence {
                        expected: u16::try_from(i).unwrap_or(u16::MAX),
                        got: it.seq,
                    },
                ));
            }
        }
        let (home, rest) = match items.split_first() {
            Some((first, rest)) if is_home_item(first) => {
                let (lat, lon) = lat_lon(first)?;
                let alt = finite(first, 7)?;
                (GeoPoint { lat, lon, alt }, rest)
            }
            _ => (home, items),
        };
        let proj = LocalProjection::new(home);

        let mut takeoff: Option<(u16, f64)> = None;
        let mut start = Vector3::zeros();
        let mut legs: Vec<Leg> = Vec::new();
        let mut ending: Option<(u16, Ending)> = None;
        let mut pending = Pending::default();
        let mut speed: Option<f64> = None;
        let mut last = start;

        for it in rest {
            let seq = it.seq;
            if let Some((_, end)) = ending {
                let ending_command = match end {
                    Ending::ReturnToLaunch { .. } => cmd::NAV_RETURN_TO_LAUNCH,
                    _ => cmd::NAV_LAND,
                };
                return Err(MissionError::at(seq, K::AfterEnding { ending_command }));
            }
            match it.command {
                cmd::NAV_TAKEOFF => {
                    if takeoff.is_some() || !legs.is_empty() || pending.first().is_some() {
                        return Err(MissionError::at(seq, K::TakeoffOutOfOrder));
                    }
                    let (n, e) = optional_horizontal(it, &proj)?.unwrap_or((0.0, 0.0));
                    // INTERFACES.md §3: param7 is the take-off altitude. In
                    // LOCAL_NED a positive z is read as that altitude (a
                    // take-off cannot go below ground), a negative z as NED down.
                    let altitude = if it.frame == frame::LOCAL_NED && it.z > 0.0 {
                        it.z
                    } else {
                        -down(it, &home)?
                    };
                    if altitude <= 0.0 {
                        return Err(MissionError::at(seq, K::TakeoffAltitude { altitude }));
                    }
                    takeoff = Some((seq, altitude));
                    start = in_range(seq, Vector3::new(n, e, -altitude))?;
                    last = start;
                }
                cmd::NAV_WAYPOINT => {
                    let to = in_range(seq, position(it, &proj)?)?;
                    let hold = finite(it, 1)?;
                    if hold < 0.0 {
                        return Err(MissionError::at(seq, K::NegativeHold { value: hold }));
                    }
                    let yaw = match it.params[3] {
                        y if y.is_nan() => None,
                        _ => Some(finite(it, 4)?),
                    };
                    if legs.is_empty() {
                        let distance = to.xy().norm();
                        if distance > limits.max_first_waypoint_distance {
                            return Err(MissionError::at(
                                seq,
                                K::FirstWaypointTooFar {
                                    distance,
                                    max: limits.max_first_waypoint_distance,
                                },
                            ));
                        }
                    }
                    if (to - last).norm() < SAME_POINT {
                        return Err(MissionError::at(seq, K::ZeroLengthLeg));
                    }
                    let p = std::mem::take(&mut pending);
                    let corridor = p.corridor.map(|(_, c)| c);
                    let arm_at_end = p.arm.and_then(|(_, a)| a);
                    if let (Some(c), Some((arm_seq, Some(arm)))) = (corridor, p.arm) {
                        // The leg ends on the centreline, so l ≤ δ there.
                        if arm > c.half_width {
                            return Err(MissionError::at(
                                arm_seq,
                                K::ArmExceedsCorridor {
                                    arm,
                                    half_width: c.half_width,
                                },
                            ));
                        }
                    }
                    if let (Some(c), Some(prev)) = (corridor, legs.last()) {
                        // ... and it starts on the centreline too.
                        if let Some(arm) = prev.arm_at_end.filter(|&a| a > c.half_width) {
                            return Err(MissionError::at(
                                p.corridor.map_or(seq, |(s, _)| s),
                                K::ArmExceedsCorridor {
                                    arm,
                                    half_width: c.half_width,
                                },
                            ));
                        }
                    }
                    legs.push(Leg {
                        item: seq,
                        to,
                        hold,
                        yaw,
                        corridor,
                        duration: p.duration.and_then(|(_, d)| d),
                        arm_at_end,
                        speed,
                    });
                    last = to;
                }
                cmd::NAV_LAND => {
                    if let Some(command) = pending.first() {
                        return Err(MissionError::at(
                            command.0,
                            K::MorphingWithoutWaypoint { command: command.1 },
                        ));
                    }
                    if let Some((n, e)) = optional_horizontal(it, &proj)? {
                        let above = in_range(seq, Vector3::new(n, e, last.z))?;
                        // A landing point of its own: fly there first, at the
                        // last waypoint's altitude, then descend.
                        if (above - last).norm() >= SAME_POINT {
                            legs.push(Leg {
                                item: seq,
                                to: above,
                                hold: 0.0,
                                yaw: None,
                                corridor: None,
                                duration: None,
                                arm_at_end: None,
                                speed,
                            });
                            last = above;
                        }
                    }
                    ending = Some((seq, Ending::Land { item: seq }));
                }
                cmd::NAV_RETURN_TO_LAUNCH => {
                    if let Some(command) = pending.first() {
                        return Err(MissionError::at(
                            command.0,
                            K::MorphingWithoutWaypoint { command: command.1 },
                        ));
                    }
                    ending = Some((seq, Ending::ReturnToLaunch { item: seq }));
                }
                cmd::DO_CHANGE_SPEED => {
                    let v = finite(it, 2)?;
                    if v != -1.0 {
                        if v <= 0.0 {
                            return Err(MissionError::at(seq, K::BadSpeed { value: v }));
                        }
                        speed = Some(v);
                    }
                }
                cmd::CORRIDOR => {
                    if pending.corridor.is_some() {
                        return Err(MissionError::at(
                            seq,
                            K::DuplicateMorphing {
                                command: cmd::CORRIDOR,
                            },
                        ));
                    }
                    let c = corridor(it, limits)?;
                    pending.corridor = Some((seq, c));
                }
                cmd::LEG_DURATION => {
                    if pending.duration.is_some() {
                        return Err(MissionError::at(
                            seq,
                            K::DuplicateMorphing {
                                command: cmd::LEG_DURATION,
                            },
                        ));
                    }
                    let d = finite(it, 1)?;
                    if d < 0.0 {
                        return Err(MissionError::at(seq, K::NegativeDuration { value: d }));
                    }
                    pending.duration = Some((seq, (d > 0.0).then_some(d)));
                }
                cmd::ARM_LENGTH => {
                    if pending.arm.is_some() {
                        return Err(MissionError::at(
                            seq,
                            K::DuplicateMorphing {
                                command: cmd::ARM_LENGTH,
                            },
                        ));
                    }
                    let a = it.params[0];
                    let arm = if a.is_nan() || a == 0.0 {
                        None
                    } else {
                        let a = finite(it, 1)?;
                        if a < limits.arm_min || a > limits.arm_max {
                            return Err(MissionError::at(
                                seq,
                                K::ArmOutOfRange {
                                    value: a,
                                    min: limits.arm_min,
                                    max: limits.arm_max,
                                },
                            ));
                        }
                        Some(a)
                    };
                    pending.arm = Some((seq, arm));
                }
                command => return Err(MissionError::at(seq, K::UnsupportedCommand { command })),
            }
        }
        if let Some((seq, command)) = pending.first() {
            return Err(MissionError::at(
                seq,
                K::MorphingWithoutWaypoint { command },
            ));
        }
        if !legs
            .iter()
            .any(|l| items[usize::from(l.item)].command == cmd::NAV_WAYPOINT)
        {
            return Err(MissionError::new(None, K::NoWaypoints));
        }
        Ok(Mission {
            home,
            takeoff,
            start,
            legs,
            ending: ending.map_or(Ending::Hover, |(_, e)| e),
            items: items.to_vec(),
        })
    }
}
