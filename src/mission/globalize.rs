//! Local NED items → the global frame ground stations use.
//!
//! MISSION_ITEM_INT carries MAV_FRAME_LOCAL_NED x/y as metres·1e4 (MAVLink
//! common.xml), but MAVProxy, MAVSDK and QGC put every x/y on the wire
//! ×1e7 as if it were latitude/longitude, and draw local params 5/6 as
//! degrees: a local mission file only means what it says to tools that
//! follow the spec. So shipped files are global; this writes them.

use super::geo::LocalProjection;
use super::{cmd, frame, GeoPoint, MissionItem};

/// MISSION_ITEM_INT's latitude/longitude units per degree.
pub const WIRE_DEGREE_SCALE: f64 = 1e7;

/// `deg` on the wire's 1e-7° grid (as the nearest double to that decimal,
/// so files print it with 7 decimals).
fn on_wire_grid(deg: f64) -> f64 {
    (deg * WIRE_DEGREE_SCALE).round() / WIRE_DEGREE_SCALE
}

/// `items` with every positional item (waypoint, loiter, take-off, land)
/// in MAV_FRAME_LOCAL_NED moved to MAV_FRAME_GLOBAL_RELATIVE_ALT about
/// `home` by [`LocalProjection`], lat/lon rounded to the wire's 1e-7°
/// (≤ 6.7 mm here) so that the file is exactly what an upload carries.
/// NaN x/y ("where the vehicle is") stay NaN; other items are unchanged.
pub fn to_global(items: &[MissionItem], home: GeoPoint) -> Vec<MissionItem> {
    let proj = LocalProjection::new(home);
    items
        .iter()
        .map(|it| {
            let positional = matches!(
                it.command,
                cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_TAKEOFF | cmd::NAV_LAND
            );
            if it.frame != frame::LOCAL_NED || !positional {
                return *it;
            }
            let (x, y) = if it.x.is_nan() || it.y.is_nan() {
                (it.x, it.y)
            } else {
                let (lat, lon) = proj.reproject(it.x, it.y);
                (on_wire_grid(lat), on_wire_grid(lon))
            };
            // Relative altitude is up; a take-off's positive local z is
            // already its altitude (INTERFACES.md §3).
            let z = if it.command == cmd::NAV_TAKEOFF && it.z > 0.0 {
                it.z
            } else {
                -it.z + 0.0
            };
            MissionItem {
                frame: frame::GLOBAL_RELATIVE_ALT,
                x,
                y,
                z,
                ..*it
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Mission, MissionLimits};

    #[test]
    fn a_local_mission_made_global_flies_the_same_legs_to_the_rounding() {
        let local = crate::mission::parse_plan(include_str!(
            "../../tests/data/paper_corridor_local_ned.plan"
        ))
        .unwrap();
        let global = to_global(&local, GeoPoint::DEFAULT_HOME);
        let shipped =
            crate::mission::parse_plan(include_str!("../../mission/paper_corridor.plan")).unwrap();
        for (g, s) in global.iter().zip(&shipped) {
            assert_eq!((g.frame, g.command), (s.frame, s.command), "item {}", g.seq);
            assert!(
                (g.x - s.x).abs() < 1e-12 && (g.y - s.y).abs() < 1e-12,
                "item {}",
                g.seq
            );
            assert_eq!(g.z, s.z, "item {}", g.seq);
        }
        let l = MissionLimits::default();
        let (a, b) = (
            Mission::from_items(&local, &l).unwrap(),
            Mission::from_items(&global, &l).unwrap(),
        );
        assert!(a
            .legs
            .iter()
            .zip(&b.legs)
            .all(|(p, q)| (p.to - q.to).norm() < 0.0068));
        assert_eq!(a.start, b.start);
    }
}
