//! Items → [`Mission`]: home, take-off, legs with their morphing
//! constraints, ending; every item checked, the first bad one named.

use super::error::{MissionError, MissionErrorKind as K};
use super::geo::LocalProjection;
use super::jump::unroll;
use super::{
    cmd, frame, is_home_item, Corridor, Ending, GeoPoint, Leg, Mission, MissionItem, MissionWarning,
};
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
    /// Fastest DO_CHANGE_SPEED accepted, m/s: the vehicle's per-axis
    /// velocity limits together (the speed of a leg along their diagonal).
    pub speed_max: f64,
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
            speed_max: v
                .limits
                .velocity_max
                .iter()
                .map(|c| c * c)
                .sum::<f64>()
                .sqrt(),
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

/// A point given by an item, or "where the vehicle already is": NaN x/y,
/// and in global frames lat = lon = 0 (PX4's and ArduPilot's "unset"), take
/// the last point's north/east; in global frames an altitude of exactly 0
/// takes the last point's altitude (ArduPilot's convention: no multirotor
/// mission flies a waypoint at ground level on purpose).
fn point_or_last(
    item: &MissionItem,
    proj: &LocalProjection,
    last: Vector3<f64>,
) -> Result<Vector3<f64>, MissionError> {
    let (n, e) = optional_horizontal(item, proj)?.unwrap_or((last.x, last.y));
    let d = if item.frame != frame::LOCAL_NED && item.z == 0.0 {
        last.z
    } else {
        down(item, &proj.origin())?
    };
    in_range(item.seq, Vector3::new(n, e, d))
}

/// Does the item leave its position unset (the vehicle stays where it is)?
fn position_unset(item: &MissionItem) -> bool {
    let horizontal = (item.x.is_nan() && item.y.is_nan())
        || (item.frame != frame::LOCAL_NED && item.x == 0.0 && item.y == 0.0);
    horizontal && ((item.frame != frame::LOCAL_NED && item.z == 0.0) || item.z.is_nan())
}

/// The state of an interpretation: what the items so far have built.
struct Interpreter<'a> {
    limits: &'a MissionLimits,
    proj: LocalProjection,
    takeoff: Option<(u16, f64)>,
    start: Vector3<f64>,
    start_hold: f64,
    legs: Vec<Leg>,
    ending: Option<Ending>,
    pending: Pending,
    /// DO_CHANGE_SPEED in force, m/s.
    speed: Option<f64>,
    /// The last navigation point.
    last: Vector3<f64>,
    warnings: Vec<MissionWarning>,
}

impl<'a> Interpreter<'a> {
    fn new(home: GeoPoint, limits: &'a MissionLimits) -> Self {
        Interpreter {
            limits,
            proj: LocalProjection::new(home),
            takeoff: None,
            start: Vector3::zeros(),
            start_hold: 0.0,
            legs: Vec::new(),
            ending: None,
            pending: Pending::default(),
            speed: None,
            last: Vector3::zeros(),
            warnings: Vec::new(),
        }
    }

    /// One item, in the order the mission flies them (jumps unrolled).
    fn item(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        if let Some(end) = self.ending {
            let ending_command = match end {
                Ending::ReturnToLaunch { .. } => cmd::NAV_RETURN_TO_LAUNCH,
                _ => cmd::NAV_LAND,
            };
            return Err(MissionError::at(it.seq, K::AfterEnding { ending_command }));
        }
        match it.command {
            cmd::NAV_TAKEOFF => self.takeoff(it),
            cmd::NAV_WAYPOINT => self.waypoint(it),
            cmd::NAV_LOITER_TIME => self.loiter_time(it),
            cmd::NAV_LAND => self.land(it),
            cmd::NAV_RETURN_TO_LAUNCH => self.return_to_launch(it),
            cmd::DO_CHANGE_SPEED => self.change_speed(it),
            cmd::CORRIDOR => self.corridor(it),
            cmd::LEG_DURATION => self.leg_duration(it),
            cmd::ARM_LENGTH => self.arm_length(it),
            cmd::CONDITION_YAW => self.ignore(it, "yaw cmd ignored: plan keeps heading 0"),
            cmd::DO_SET_SERVO | cmd::DO_SET_ACTUATOR => {
                self.ignore(it, "servo/actuator ignored: MPC owns outputs")
            }
            command => Err(MissionError::at(it.seq, K::UnsupportedCommand { command })),
        }
    }

    /// Accepted, with a warning that says why it does nothing here.
    fn ignore(&mut self, it: &MissionItem, why: &'static str) -> Result<(), MissionError> {
        self.warnings.push(MissionWarning {
            item: it.seq,
            command: it.command,
            why: why.into(),
        });
        Ok(())
    }

    /// NAV_TAKEOFF: before any waypoint, once; the plan starts above it.
    fn takeoff(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        let seq = it.seq;
        if self.takeoff.is_some() || !self.legs.is_empty() || self.pending.first().is_some() {
            return Err(MissionError::at(seq, K::TakeoffOutOfOrder));
        }
        let (n, e) = optional_horizontal(it, &self.proj)?.unwrap_or((0.0, 0.0));
        // INTERFACES.md §3: param7 is the take-off altitude. In LOCAL_NED a
        // positive z is read as that altitude (a take-off cannot go below
        // ground), a negative z as NED down.
        let altitude = if it.frame == frame::LOCAL_NED && it.z > 0.0 {
            it.z
        } else {
            -down(it, &self.proj.origin())?
        };
        if altitude <= 0.0 {
            return Err(MissionError::at(seq, K::TakeoffAltitude { altitude }));
        }
        self.takeoff = Some((seq, altitude));
        self.start = in_range(seq, Vector3::new(n, e, -altitude))?;
        self.last = self.start;
        Ok(())
    }

    /// NAV_WAYPOINT: a leg to its point (hold param1 s, yaw param4) that
    /// takes the morphing items waiting for it. One whose position is unset
    /// is a rest where the vehicle is (its hold added there).
    fn waypoint(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        let hold = finite(it, 1)?;
        if hold < 0.0 {
            return Err(MissionError::at(it.seq, K::NegativeHold { value: hold }));
        }
        let yaw = match it.params[3] {
            y if y.is_nan() => None,
            _ => Some(finite(it, 4)?),
        };
        if position_unset(it) {
            require_position_frame(it)?;
            return self.rest(it, hold);
        }
        let to = point_or_last(it, &self.proj, self.last)?;
        self.leg_to(it.seq, to, hold, yaw)
    }

    /// NAV_LOITER_TIME: hover param1 s at its point (a rest point: the
    /// vehicle stops there); at the last point when its position is unset.
    fn loiter_time(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        let hold = finite(it, 1)?;
        if hold < 0.0 {
            return Err(MissionError::at(it.seq, K::NegativeHold { value: hold }));
        }
        if position_unset(it) {
            require_position_frame(it)?;
            return self.rest(it, hold);
        }
        let to = point_or_last(it, &self.proj, self.last)?;
        if (to - self.last).norm() < SAME_POINT {
            return self.rest(it, hold);
        }
        self.leg_to(it.seq, to, hold, None)
    }

    /// A rest of `hold` s where the vehicle is: after the last leg, or at
    /// the start (after the take-off) before the first.
    fn rest(&mut self, it: &MissionItem, hold: f64) -> Result<(), MissionError> {
        if let Some((seq, command)) = self.pending.first() {
            return Err(MissionError::at(
                seq,
                K::MorphingWithoutWaypoint { command },
            ));
        }
        match self.legs.last_mut() {
            Some(leg) => leg.hold += hold,
            None if self.takeoff.is_some() => self.start_hold += hold,
            None => {
                // Without a take-off the start is not known until the
                // vehicle's hover is given: nowhere to rest yet.
                return Err(MissionError::at(it.seq, K::ZeroLengthLeg));
            }
        }
        Ok(())
    }

    /// A leg from the last point to `to`, with the morphing items waiting.
    fn leg_to(
        &mut self,
        seq: u16,
        to: Vector3<f64>,
        hold: f64,
        yaw: Option<f64>,
    ) -> Result<(), MissionError> {
        if self.legs.is_empty() {
            let distance = to.xy().norm();
            let max = self.limits.max_first_waypoint_distance;
            if distance > max {
                return Err(MissionError::at(
                    seq,
                    K::FirstWaypointTooFar { distance, max },
                ));
            }
        }
        if (to - self.last).norm() < SAME_POINT {
            return Err(MissionError::at(seq, K::ZeroLengthLeg));
        }
        let p = std::mem::take(&mut self.pending);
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
        if let (Some(c), Some(prev)) = (corridor, self.legs.last()) {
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
        self.legs.push(Leg {
            item: seq,
            to,
            hold,
            yaw,
            corridor,
            duration: p.duration.and_then(|(_, d)| d),
            arm_at_end,
            speed: self.speed,
        });
        self.last = to;
        Ok(())
    }

    /// Morphing items must have a leg to apply to before the mission ends.
    fn nothing_pending(&self) -> Result<(), MissionError> {
        match self.pending.first() {
            Some((seq, command)) => Err(MissionError::at(
                seq,
                K::MorphingWithoutWaypoint { command },
            )),
            None => Ok(()),
        }
    }

    /// NAV_LAND: ends the plan above the last point, or flies a leg to the
    /// point above its own position first if it gives one.
    fn land(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        self.nothing_pending()?;
        let seq = it.seq;
        if let Some((n, e)) = optional_horizontal(it, &self.proj)? {
            let above = in_range(seq, Vector3::new(n, e, self.last.z))?;
            // A landing point of its own: fly there first, at the last
            // point's altitude, then descend.
            if (above - self.last).norm() >= SAME_POINT {
                self.legs.push(Leg::straight(seq, above, self.speed));
                self.last = above;
            }
        }
        self.ending = Some(Ending::Land { item: seq });
        Ok(())
    }

    /// NAV_RETURN_TO_LAUNCH: ends the plan where it is; the commander flies home.
    fn return_to_launch(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        self.nothing_pending()?;
        self.ending = Some(Ending::ReturnToLaunch { item: it.seq });
        Ok(())
    }

    /// DO_CHANGE_SPEED: param2 m/s (−1: no change) limits the legs that
    /// follow; refused above what the vehicle can fly. Climb and descent
    /// speeds (param1 2, 3) are not limits the planner takes: ignored.
    fn change_speed(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        let kind = it.params[0];
        if kind == 2.0 || kind == 3.0 {
            return self.ignore(it, "climb/descent speed ignored");
        }
        let v = finite(it, 2)?;
        if v == -1.0 {
            return Ok(());
        }
        if v <= 0.0 {
            return Err(MissionError::at(it.seq, K::BadSpeed { value: v }));
        }
        if v > self.limits.speed_max {
            return Err(MissionError::at(
                it.seq,
                K::SpeedAboveVehicle {
                    value: v,
                    max: self.limits.speed_max,
                },
            ));
        }
        self.speed = Some(v);
        Ok(())
    }

    fn corridor(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        if self.pending.corridor.is_some() {
            return Err(duplicate(it));
        }
        let c = corridor(it, self.limits)?;
        self.pending.corridor = Some((it.seq, c));
        Ok(())
    }

    fn leg_duration(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        if self.pending.duration.is_some() {
            return Err(duplicate(it));
        }
        let d = finite(it, 1)?;
        if d < 0.0 {
            return Err(MissionError::at(it.seq, K::NegativeDuration { value: d }));
        }
        self.pending.duration = Some((it.seq, (d > 0.0).then_some(d)));
        Ok(())
    }

    fn arm_length(&mut self, it: &MissionItem) -> Result<(), MissionError> {
        if self.pending.arm.is_some() {
            return Err(duplicate(it));
        }
        let a = it.params[0];
        let arm = if a.is_nan() || a == 0.0 {
            None
        } else {
            let (min, max) = (self.limits.arm_min, self.limits.arm_max);
            // Params travel as f32: a bound sent over MAVLink arrives a hair
            // off it (0.18 → 0.18000000715) and is still that bound.
            let a = match finite(it, 1)? {
                a if a as f32 == min as f32 => min,
                a if a as f32 == max as f32 => max,
                a => a,
            };
            if a < min || a > max {
                return Err(MissionError::at(
                    it.seq,
                    K::ArmOutOfRange { value: a, min, max },
                ));
            }
            Some(a)
        };
        self.pending.arm = Some((it.seq, arm));
        Ok(())
    }

    fn finish(self, home: GeoPoint, items: &[MissionItem]) -> Result<Mission, MissionError> {
        self.nothing_pending()?;
        // Something to fly: a take-off (then hover, land or RTL), or a leg.
        if self.takeoff.is_none()
            && !self
                .legs
                .iter()
                .any(|l| items[usize::from(l.item)].command != cmd::NAV_LAND)
        {
            return Err(MissionError::new(None, K::NoWaypoints));
        }
        Ok(Mission {
            home,
            takeoff: self.takeoff,
            start: self.start,
            start_hold: self.start_hold,
            legs: self.legs,
            ending: self.ending.unwrap_or(Ending::Hover),
            items: items.to_vec(),
            warnings: self.warnings,
        })
    }
}

/// A second morphing item of one kind for the same leg.
fn duplicate(it: &MissionItem) -> MissionError {
    MissionError::at(
        it.seq,
        K::DuplicateMorphing {
            command: it.command,
        },
    )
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
        let (home, first) = match items.first() {
            Some(h) if is_home_item(h) => {
                let (lat, lon) = lat_lon(h)?;
                let alt = finite(h, 7)?;
                (GeoPoint { lat, lon, alt }, 1)
            }
            _ => (home, 0),
        };
        let mut m = Interpreter::new(home, limits);
        for it in unroll(items, first, limits.max_items)? {
            m.item(&it)?;
        }
        m.finish(home, items)
    }
}
