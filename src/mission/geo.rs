//! Global ↔ local NED about home.
//!
//! The projection is PX4's `map_projection` (azimuthal equidistant on a
//! sphere of radius [`EARTH_RADIUS`]): distances and bearings from home are
//! exact on that sphere, so a waypoint 100 m north of home is at north =
//! 100 m. Using the same projection as PX4 means a global mission flown by
//! this service and by a PX4 vehicle ends at the same local points.
//!
//! Accuracy against the WGS-84 ellipsoid: the sphere's radius differs from
//! the ellipsoid's local radii of curvature by up to ~0.3 % at mid
//! latitudes, so a point 1 km from home is placed within ~3 m of its
//! ellipsoidal position (~0.3 m at 100 m). Missions are limited to 1 km from
//! home for the first waypoint; the round trip local → global → local is
//! exact to well below a millimetre (f64 arithmetic, tested).

use super::GeoPoint;
use nalgebra::Vector3;

/// Mean Earth radius PX4 uses (`CONSTANTS_RADIUS_OF_EARTH`), m.
pub const EARTH_RADIUS: f64 = 6_371_000.0;

/// A local tangent plane (north, east, down) about an origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalProjection {
    origin: GeoPoint,
    lat0: f64,
    lon0: f64,
    sin_lat0: f64,
    cos_lat0: f64,
}

impl LocalProjection {
    pub fn new(origin: GeoPoint) -> Self {
        let lat0 = origin.lat.to_radians();
        let lon0 = origin.lon.to_radians();
        LocalProjection {
            origin,
            lat0,
            lon0,
            sin_lat0: lat0.sin(),
            cos_lat0: lat0.cos(),
        }
    }

    pub fn origin(&self) -> GeoPoint {
        self.origin
    }

    /// Latitude/longitude in degrees → (north, east) in metres.
    pub fn project(&self, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
        let lat = lat_deg.to_radians();
        let dlon = lon_deg.to_radians() - self.lon0;
        let (sin_lat, cos_lat) = lat.sin_cos();
        let cos_dlon = dlon.cos();
        let arg = (self.sin_lat0 * sin_lat + self.cos_lat0 * cos_lat * cos_dlon).clamp(-1.0, 1.0);
        let c = arg.acos();
        // k = c / sin c → 1 as c → 0; only k depends on the ill-conditioned
        // acos, and k's error there is O(c·δc), negligible.
        let k = if c.abs() > 1e-12 { c / c.sin() } else { 1.0 };
        let north =
            k * (self.cos_lat0 * sin_lat - self.sin_lat0 * cos_lat * cos_dlon) * EARTH_RADIUS;
        let east = k * cos_lat * dlon.sin() * EARTH_RADIUS;
        (north, east)
    }

    /// (north, east) in metres → latitude/longitude in degrees.
    pub fn reproject(&self, north: f64, east: f64) -> (f64, f64) {
        let x = north / EARTH_RADIUS;
        let y = east / EARTH_RADIUS;
        let c = x.hypot(y);
        if c == 0.0 {
            return (self.origin.lat, self.origin.lon);
        }
        let (sin_c, cos_c) = c.sin_cos();
        let lat = (cos_c * self.sin_lat0 + x * sin_c * self.cos_lat0 / c)
            .clamp(-1.0, 1.0)
            .asin();
        let lon =
            self.lon0 + (y * sin_c).atan2(c * self.cos_lat0 * cos_c - x * self.sin_lat0 * sin_c);
        // Keep longitude in [-180, 180] when the point lies across the
        // antimeridian; `project` is periodic in longitude either way.
        let mut lon = lon.to_degrees();
        if lon > 180.0 {
            lon -= 360.0;
        } else if lon < -180.0 {
            lon += 360.0;
        }
        (lat.to_degrees(), lon)
    }

    /// A geodetic point (altitude AMSL) → local NED about the origin.
    pub fn to_ned(&self, p: &GeoPoint) -> Vector3<f64> {
        let (n, e) = self.project(p.lat, p.lon);
        Vector3::new(n, e, -(p.alt - self.origin.alt))
    }

    /// Local NED about the origin → a geodetic point (altitude AMSL).
    pub fn to_geo(&self, ned: &Vector3<f64>) -> GeoPoint {
        let (lat, lon) = self.reproject(ned.x, ned.y);
        GeoPoint {
            lat,
            lon,
            alt: self.origin.alt - ned.z,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: GeoPoint = GeoPoint::DEFAULT_HOME;

    /// Great-circle distance by the haversine formula: an independent check
    /// of the projection's distances (azimuthal equidistant keeps them).
    fn haversine(a: (f64, f64), b: (f64, f64)) -> f64 {
        let (la1, lo1) = (a.0.to_radians(), a.1.to_radians());
        let (la2, lo2) = (b.0.to_radians(), b.1.to_radians());
        let h = ((la2 - la1) / 2.0).sin().powi(2)
            + la1.cos() * la2.cos() * ((lo2 - lo1) / 2.0).sin().powi(2);
        2.0 * EARTH_RADIUS * h.sqrt().asin()
    }

    #[test]
    fn point_100_m_north_is_at_north_100() {
        let p = LocalProjection::new(HOME);
        let dlat = (100.0 / EARTH_RADIUS).to_degrees();
        let (n, e) = p.project(HOME.lat + dlat, HOME.lon);
        assert!((n - 100.0).abs() < 1e-6, "north {n}");
        assert!(e.abs() < 1e-9, "east {e}");
    }

    #[test]
    fn point_100_m_east_is_at_east_100() {
        let p = LocalProjection::new(HOME);
        // 100 m along the parallel; the great circle to it is a hair shorter
        // and bends north by d²·tan(lat)/(2R) ≈ 0.85 mm.
        let dlon = (100.0 / (EARTH_RADIUS * HOME.lat.to_radians().cos())).to_degrees();
        let (n, e) = p.project(HOME.lat, HOME.lon + dlon);
        assert!((e - 100.0).abs() < 1e-3, "east {e}");
        assert!(n > 0.0 && n < 2e-3, "north {n}");
        let d = haversine((HOME.lat, HOME.lon), (HOME.lat, HOME.lon + dlon));
        assert!((n.hypot(e) - d).abs() < 1e-6);
    }

    #[test]
    fn distances_match_haversine_up_to_a_km() {
        let p = LocalProjection::new(HOME);
        for &(n, e) in &[(1000.0, 0.0), (-700.0, 700.0), (3.0, -999.0), (0.01, 0.02)] {
            let (lat, lon) = p.reproject(n, e);
            let d = haversine((HOME.lat, HOME.lon), (lat, lon));
            assert!((f64::hypot(n, e) - d).abs() < 1e-6, "{n},{e}: {d}");
        }
    }

    #[test]
    fn local_global_round_trip_below_a_millimetre() {
        for home in [
            HOME,
            GeoPoint {
                lat: -33.9,
                lon: 151.2,
                alt: 5.0,
            },
            GeoPoint {
                lat: 0.0,
                lon: -179.9995,
                alt: 0.0,
            },
        ] {
            let p = LocalProjection::new(home);
            for &(n, e, d) in &[
                (123.4, -56.7, -8.9),
                (-999.0, 999.0, 3.0),
                (0.0, 0.0, 0.0),
                (1e-4, 0.0, -1.0),
            ] {
                let ned = Vector3::new(n, e, d);
                let back = p.to_ned(&p.to_geo(&ned));
                assert!((back - ned).norm() < 1e-3, "{home:?} {ned:?} → {back:?}");
                assert!((back - ned).norm() < 1e-6);
            }
        }
    }

    #[test]
    fn altitude_is_down_from_home() {
        let p = LocalProjection::new(HOME);
        let ned = p.to_ned(&GeoPoint {
            alt: HOME.alt + 10.0,
            ..HOME
        });
        assert_eq!(ned, Vector3::new(0.0, 0.0, -10.0));
    }
}
