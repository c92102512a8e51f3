//! The CLI's position bursts, `AMP@T[:DIR]` (INTERFACES.md §1; parsed by
//! `morphlink_sim::BurstSpec`, which the SITL shares): AMP metres at T
//! seconds of flight, DIR `up` (default; the seed's Fig. 8 shows its burst
//! in z), `side` (horizontal, across the leg being flown at T, to its
//! right) or an NED vector `n,e,d`. Only `side` needs the plan.

use super::FlightError;
use crate::planner::trajectory::Trajectory;
use morphlink_sim::{BurstDirection, BurstSpec, DisturbanceConfig};
use nalgebra::Vector3;

/// The plant's disturbance for `spec` in a flight of `trajectory` (flight
/// time 0 is the plan's start); without the plan a `side` burst is refused.
pub fn resolve(
    spec: &str,
    trajectory: Option<&Trajectory>,
) -> Result<DisturbanceConfig, FlightError> {
    let b = BurstSpec::parse(spec).ok_or_else(|| FlightError::DisturbanceSpec(spec.to_string()))?;
    let across = match (b.direction, trajectory) {
        (BurstDirection::Side, None) => return Err(FlightError::DisturbanceNeedsPlan),
        (BurstDirection::Side, Some(tr)) => Some(across_leg(tr, tr.start_time() + b.time)),
        _ => None,
    };
    b.to_disturbance(across)
        .ok_or(FlightError::DisturbanceNeedsPlan)
}

/// Horizontal unit vector to the right of the plan's leg at plan time `t`
/// (the segment's start to end); east if that leg is vertical.
fn across_leg(tr: &Trajectory, t: f64) -> Vector3<f64> {
    let Some(seg) = tr.segments.get(tr.segment_index(t)) else {
        return Vector3::new(0.0, 1.0, 0.0);
    };
    let d = tr.position(seg.t0 + seg.duration) - tr.position(seg.t0);
    let h = Vector3::new(d.x, d.y, 0.0);
    if h.norm() < 1e-6 {
        return Vector3::new(0.0, 1.0, 0.0);
    }
    let f = h.normalize();
    // Right of forward in NED: rotate +90° about down.
    Vector3::new(-f.y, f.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::trajectory::Segment;

    fn north_leg() -> Trajectory {
        Trajectory {
            segments: vec![Segment {
                t0: 0.0,
                duration: 4.0,
                control: [
                    vec![0.0, 0.0, 2.0, 2.0],
                    vec![0.0; 4],
                    vec![-1.0; 4],
                    vec![0.15; 4],
                ],
            }],
            yaw: 0.0,
        }
    }

    #[test]
    fn parses_up_side_and_vectors_and_refuses_the_rest() {
        let up = resolve("0.3@2", None).unwrap();
        assert_eq!((up.time, up.offset), (2.0, [0.0, 0.0, -0.3]));
        let v = resolve("0.5@1:0,3,4", None).unwrap();
        assert!((Vector3::from(v.offset) - Vector3::new(0.0, 0.3, 0.4)).norm() < 1e-12);
        // Across a northbound leg, to its right: east.
        assert!(matches!(
            resolve("0.2@1:side", None),
            Err(FlightError::DisturbanceNeedsPlan)
        ));
        let s = resolve("0.2@1:side", Some(&north_leg())).unwrap();
        assert!((Vector3::from(s.offset) - Vector3::new(0.0, 0.2, 0.0)).norm() < 1e-12);
        for bad in [
            "lots",
            "0.1",
            "0.1@-1",
            "0.1@3:left",
            "0.1@3:0,0",
            "0.1@3:0,0,0",
        ] {
            let e = resolve(bad, None).unwrap_err().to_string();
            assert!(e.contains("AMP@T"), "{bad}: {e}");
        }
    }
}
