//! Home — the geodetic point at the FC's local NED origin, about which
//! global-frame missions are converted — learnt from the flight controller
//! unless `--home` overrides it.
//!
//! Sources, strongest first: `--home`; HOME_POSITION from the FC (PX4 and
//! ArduPilot send it; its x, y, z place home in local NED, so the origin is
//! home shifted back by them); a GLOBAL_POSITION_INT paired with the
//! LOCAL_POSITION_NED of the same FC time (the origin is the global fix
//! shifted back by the local position). The pairing is used once: later
//! fixes carry noise and would make missions move under the vehicle.

use mavlink::dialects::common::{
    GLOBAL_POSITION_INT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
};
use nalgebra::Vector3;

use crate::mission::geo::LocalProjection;
use crate::mission::{frame, is_home_item, GeoPoint, MissionItem};

/// Where the home in use came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomeSource {
    /// `--home`: never replaced.
    Override,
    /// The FC's HOME_POSITION.
    FcHome,
    /// The FC's first global fix, paired with its local position.
    FcFix,
}

/// The home in use and how it was learnt.
#[derive(Debug, Clone, Default)]
pub struct Home {
    home: Option<(GeoPoint, HomeSource)>,
    global: Option<GLOBAL_POSITION_INT_DATA>,
    local: Option<LOCAL_POSITION_NED_DATA>,
}

impl Home {
    /// Start with `--home` (fixed) or nothing (learnt from the FC).
    pub fn new(fixed: Option<GeoPoint>) -> Self {
        Home {
            home: fixed.map(|h| (h, HomeSource::Override)),
            global: None,
            local: None,
        }
    }

    pub fn get(&self) -> Option<GeoPoint> {
        self.home.map(|(h, _)| h)
    }

    pub fn source(&self) -> Option<HomeSource> {
        self.home.map(|(_, s)| s)
    }

    /// An FC HOME_POSITION. Returns the new home if it changed.
    pub fn on_home_position(&mut self, h: &HOME_POSITION_DATA) -> Option<GeoPoint> {
        if self.source() == Some(HomeSource::Override) {
            return None;
        }
        let at = GeoPoint {
            lat: h.latitude as f64 * 1e-7,
            lon: h.longitude as f64 * 1e-7,
            alt: h.altitude as f64 * 1e-3,
        };
        let origin = origin_of(at, Vector3::new(h.x as f64, h.y as f64, h.z as f64))?;
        self.set(origin, HomeSource::FcHome)
    }

    /// An FC GLOBAL_POSITION_INT.
    pub fn on_global(&mut self, g: &GLOBAL_POSITION_INT_DATA) -> Option<GeoPoint> {
        if self.home.is_some() {
            return None;
        }
        self.global = Some(g.clone());
        self.try_pair()
    }

    /// An FC LOCAL_POSITION_NED (whichever of the pair comes second
    /// completes it).
    pub fn on_local(&mut self, l: &LOCAL_POSITION_NED_DATA) -> Option<GeoPoint> {
        if self.home.is_some() {
            return None;
        }
        self.local = Some(l.clone());
        self.try_pair()
    }

    fn try_pair(&mut self) -> Option<GeoPoint> {
        let (g, l) = (self.global.as_ref()?, self.local.as_ref()?);
        if g.time_boot_ms != l.time_boot_ms || (g.lat == 0 && g.lon == 0) {
            return None;
        }
        let at = GeoPoint {
            lat: g.lat as f64 * 1e-7,
            lon: g.lon as f64 * 1e-7,
            alt: g.alt as f64 * 1e-3,
        };
        let origin = origin_of(at, Vector3::new(l.x as f64, l.y as f64, l.z as f64))?;
        self.set(origin, HomeSource::FcFix)
    }

    fn set(&mut self, h: GeoPoint, source: HomeSource) -> Option<GeoPoint> {
        let changed = self.get() != Some(h);
        self.home = Some((h, source));
        changed.then_some(h)
    }
}

/// The NED origin that puts the geodetic point `at` at local `ned`: the
/// projection inverted by fixed-point iteration (exact to well below a
/// millimetre for offsets of kilometres).
pub fn origin_of(at: GeoPoint, ned: Vector3<f64>) -> Option<GeoPoint> {
    let ok = at.lat.is_finite()
        && at.lon.is_finite()
        && at.alt.is_finite()
        && at.lat.abs() <= 90.0
        && at.lon.abs() <= 180.0
        && ned.iter().all(|v| v.is_finite());
    if !ok {
        return None;
    }
    let mut o = GeoPoint {
        alt: at.alt + ned.z,
        ..at
    };
    for _ in 0..4 {
        // Where `ned` lands about the current guess; move the guess by the
        // miss.
        let (lat, lon) = LocalProjection::new(o).reproject(ned.x, ned.y);
        o.lat += at.lat - lat;
        o.lon += at.lon - lon;
    }
    Some(o)
}

/// Does this mission need the vehicle's home: a global-frame item and no
/// home item of its own?
pub fn needs_home(items: &[MissionItem]) -> bool {
    let global = |f: u8| {
        matches!(
            f,
            frame::GLOBAL
                | frame::GLOBAL_RELATIVE_ALT
                | frame::GLOBAL_INT
                | frame::GLOBAL_RELATIVE_ALT_INT
        )
    };
    let own = items.first().is_some_and(is_home_item);
    !own && items.iter().any(|i| global(i.frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: GeoPoint = GeoPoint {
        lat: -33.865,
        lon: 151.209,
        alt: 30.0,
    };

    #[test]
    fn origin_of_inverts_the_projection() {
        for ned in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(3.0, -4.0, -2.0),
            Vector3::new(800.0, 600.0, -120.0),
        ] {
            let p = LocalProjection::new(H);
            let (lat, lon) = p.reproject(ned.x, ned.y);
            let at = GeoPoint {
                lat,
                lon,
                alt: H.alt - ned.z,
            };
            let o = origin_of(at, ned).unwrap();
            let (n, e) = LocalProjection::new(o).project(lat, lon);
            assert!(
                (n - ned.x).abs() < 1e-4 && (e - ned.y).abs() < 1e-4,
                "{n} {e}"
            );
            assert!((o.lat - H.lat).abs() < 1e-9 && (o.lon - H.lon).abs() < 1e-9);
            assert!((o.alt - H.alt).abs() < 1e-9);
        }
        assert!(origin_of(GeoPoint { lat: f64::NAN, ..H }, Vector3::zeros()).is_none());
    }

    fn global(t: u32, lat: f64, lon: f64, alt: f64) -> GLOBAL_POSITION_INT_DATA {
        GLOBAL_POSITION_INT_DATA {
            time_boot_ms: t,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: (alt * 1e3).round() as i32,
            ..Default::default()
        }
    }

    fn local(t: u32, x: f32, y: f32, z: f32) -> LOCAL_POSITION_NED_DATA {
        LOCAL_POSITION_NED_DATA {
            time_boot_ms: t,
            x,
            y,
            z,
            ..Default::default()
        }
    }

    #[test]
    fn learnt_once_from_a_paired_fix_then_replaced_by_home_position() {
        let mut h = Home::new(None);
        assert_eq!(h.get(), None);
        // A fix without the local position of the same time is not used.
        assert_eq!(h.on_global(&global(10, H.lat, H.lon, H.alt)), None);
        assert_eq!(h.on_local(&local(20, 0.0, 0.0, 0.0)), None);
        // The pair of t = 30, vehicle 2 m east of the origin, 1 m up.
        let p = LocalProjection::new(H);
        let (lat, lon) = p.reproject(0.0, 2.0);
        h.on_local(&local(30, 0.0, 2.0, -1.0));
        let got = h.on_global(&global(30, lat, lon, H.alt + 1.0)).unwrap();
        assert!((got.lat - H.lat).abs() < 2e-7 && (got.lon - H.lon).abs() < 2e-7);
        assert!((got.alt - H.alt).abs() < 1e-3);
        assert_eq!(h.source(), Some(HomeSource::FcFix));
        // Later fixes do not move it.
        assert_eq!(h.on_global(&global(40, 0.5, 0.5, 0.0)), None);
        assert_eq!(h.on_local(&local(40, 0.0, 0.0, 0.0)), None);
        // HOME_POSITION does; its x, y, z shift the origin.
        let hp = HOME_POSITION_DATA {
            latitude: (H.lat * 1e7) as i32,
            longitude: (H.lon * 1e7) as i32,
            altitude: 40_000,
            z: 10.0,
            ..Default::default()
        };
        let got = h.on_home_position(&hp).unwrap();
        assert_eq!(h.source(), Some(HomeSource::FcHome));
        assert!((got.alt - 50.0).abs() < 1e-9, "{got:?}");
        assert_eq!(h.on_home_position(&hp), None, "unchanged");
    }

    #[test]
    fn the_override_stays() {
        let mut h = Home::new(Some(H));
        let hp = HOME_POSITION_DATA {
            latitude: 10,
            longitude: 10,
            ..Default::default()
        };
        assert_eq!(h.on_home_position(&hp), None);
        h.on_local(&local(1, 0.0, 0.0, 0.0));
        assert_eq!(h.on_global(&global(1, 1.0, 1.0, 1.0)), None);
        assert_eq!(h.get(), Some(H));
        assert_eq!(h.source(), Some(HomeSource::Override));
    }

    #[test]
    fn needs_home_only_for_global_items_without_a_home_item() {
        let it = |seq, frame| MissionItem {
            seq,
            frame,
            command: 16,
            current: false,
            autocontinue: true,
            params: [0.0; 4],
            x: 47.0,
            y: 8.0,
            z: 5.0,
        };
        assert!(!needs_home(&[
            it(0, frame::LOCAL_NED),
            it(1, frame::LOCAL_NED)
        ]));
        assert!(needs_home(&[
            it(0, frame::LOCAL_NED),
            it(1, frame::GLOBAL_RELATIVE_ALT)
        ]));
        assert!(!needs_home(&[
            it(0, frame::GLOBAL),
            it(1, frame::GLOBAL_RELATIVE_ALT)
        ]));
        assert!(!needs_home(&[]));
    }
}
