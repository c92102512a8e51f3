//! Mid-flight re-planning: a mission uploaded while a mission is flown is
//! planned from the reference state at a take-over time a little ahead, and
//! the new trajectory is spliced onto the old one at that instant, so the
//! reference (position to snap and the arm) stays continuous.

use nalgebra::Vector3;

use crate::planner::trajectory::{Segment, Trajectory, DIMS};
use crate::planner::StartState;

/// Shortest take-over margin, s of FC time: five control periods (4 ms).
/// Nothing needs more: the new plan starts from the reference's own state
/// there (position to jerk, arm), so the MPC's preview changes only
/// beyond the take-over, smoothly.
pub const MIN_MARGIN_S: f64 = 0.02;
/// Added to the expected planning time, wall s: the result's way back from
/// the planning worker to the core.
const PAD_S: f64 = 0.01;
/// Planning attempts for one upload before it is refused (each one that
/// finishes after its take-over time is retried with a 4× margin, sized
/// from that attempt's own measured time).
pub const MAX_ATTEMPTS: u32 = 4;

/// The state of `traj` at its time `t`: what a plan taking over there must
/// start from (beyond the end: hover at the end point).
pub fn state_at(traj: &Trajectory, t: f64) -> StartState {
    let d = |k| traj.eval(t, k);
    let xyz = |v: nalgebra::Vector4<f64>| Vector3::new(v[0], v[1], v[2]);
    let (p, v) = (d(0), d(1));
    StartState {
        pos: xyz(p),
        vel: xyz(v),
        acc: xyz(d(2)),
        jerk: xyz(d(3)),
        arm: p[3],
        arm_rate: v[3],
    }
}

/// FC-time margin before a new plan takes over: the planning time expected
/// (wall s, from the last first-timing plan, padded) at the rate FC time
/// runs against the wall clock (a lockstep SITL runs faster than real
/// time), four times longer for each attempt that came too late (planning
/// time varies several-fold with the state it starts from and the load).
pub fn margin(expected_plan_wall_s: f64, fc_rate: f64, attempt: u32) -> f64 {
    let wall = expected_plan_wall_s.max(0.0) * 1.5 + PAD_S;
    (wall * rate_or_real(fc_rate)).max(MIN_MARGIN_S) * 4f64.powi(attempt.min(8) as i32)
}

/// FC time ahead at which the full timing of the rest of a mission taken
/// over in flight can take over (`refine`): the full timing's expected
/// wall time, padded as the old single-plan margin was. Late only costs
/// the re-timing, never the flight.
pub fn refine_lead(expected_full_wall_s: f64, fc_rate: f64) -> f64 {
    let wall = expected_full_wall_s.max(0.0) * 1.5 + 0.3;
    (wall * rate_or_real(fc_rate)).max(0.5)
}

/// FC time per wall second; real time when the estimate is unusable.
fn rate_or_real(fc_rate: f64) -> f64 {
    if fc_rate.is_finite() && fc_rate > 0.0 {
        fc_rate
    } else {
        1.0
    }
}

/// The left part of `seg`, from its start to absolute time `t` (inside it),
/// by de Casteljau subdivision: the same polynomial, fewer seconds.
fn left_of(seg: &Segment, t: f64) -> Segment {
    let s = ((t - seg.t0) / seg.duration).clamp(0.0, 1.0);
    let control = std::array::from_fn(|d| {
        let mut c = seg.control[d].clone();
        let n = c.len();
        let mut left = Vec::with_capacity(n);
        for k in 0..n {
            left.push(c[0]);
            for i in 0..(n - k - 1) {
                c[i] = (1.0 - s) * c[i] + s * c[i + 1];
            }
        }
        left
    });
    Segment {
        t0: seg.t0,
        duration: seg.duration * s,
        control,
    }
}

/// One trajectory in the new plan's time base (t = 0 at the take-over):
/// `old` (whose time is `shift` s ahead of the new base, i.e. old time =
/// new time + `shift`) up to the take-over, from `from` (new time base) on,
/// then `new`. Old segments that ended before `from` are dropped.
pub fn splice(old: &Trajectory, shift: f64, from: f64, new: &Trajectory) -> Trajectory {
    let mut segments = Vec::new();
    for seg in &old.segments {
        let (t0, t1) = (seg.t0 - shift, seg.t1() - shift);
        if t1 <= from || t0 >= 0.0 {
            continue;
        }
        let mut s = if t1 > 0.0 {
            left_of(seg, shift)
        } else {
            seg.clone()
        };
        s.t0 -= shift;
        if s.duration > 1e-9 {
            segments.push(s);
        }
    }
    segments.extend(new.segments.iter().cloned());
    debug_assert!(segments.iter().all(|s| s.control.len() == DIMS));
    Trajectory {
        segments,
        yaw: new.yaw,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::commander::smooth_move;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn state_at_is_the_trajectory_and_its_derivatives() {
        let tr = smooth_move(
            0.0,
            Vector3::zeros(),
            Vector3::new(4.0, 0.0, -2.0),
            0.15,
            0.0,
            1.0,
        );
        let mid = tr.end_time() / 2.0;
        let s = state_at(&tr, mid);
        for k in 0..3 {
            assert!(close(s.pos[k], tr.eval(mid, 0)[k]));
            assert!(close(s.vel[k], tr.eval(mid, 1)[k]));
            assert!(close(s.acc[k], tr.eval(mid, 2)[k]));
            assert!(close(s.jerk[k], tr.eval(mid, 3)[k]));
        }
        assert!(s.vel.x > 0.5, "moving at mid-move: {:?}", s.vel);
        // Past the end: hover at the end point.
        let e = state_at(&tr, tr.end_time() + 3.0);
        assert!((e.pos - Vector3::new(4.0, 0.0, -2.0)).norm() < 1e-12);
        assert_eq!(e.vel, Vector3::zeros());
        assert_eq!(e.jerk, Vector3::zeros());
        assert!(close(e.arm, 0.15) && e.arm_rate == 0.0);
    }

    #[test]
    fn splice_keeps_the_old_reference_before_and_the_new_after() {
        // Old: a move flown in a time base 10 s ahead of the new one.
        let old = smooth_move(
            7.0,
            Vector3::zeros(),
            Vector3::new(6.0, 2.0, -3.0),
            0.15,
            0.0,
            1.0,
        );
        let shift = 10.0; // take-over at old time 10 (inside the move)
        assert!(old.start_time() < shift && shift < old.end_time());
        let start = state_at(&old, shift);
        let new = smooth_move(0.0, start.pos, Vector3::new(0.0, 0.0, -1.0), 0.15, 0.0, 1.0);
        let s = splice(&old, shift, -2.0, &new);
        // Before the take-over: the old reference, every derivative.
        for t in [-2.0, -1.3, -0.4, -1e-3] {
            for k in 0..4 {
                let (a, b) = (s.eval(t, k), old.eval(t + shift, k));
                for d in 0..4 {
                    assert!(close(a[d], b[d]), "t {t} order {k} dim {d}: {a} vs {b}");
                }
            }
        }
        // After: the new one.
        for t in [0.0, 0.5, 3.0, new.end_time()] {
            assert_eq!(s.eval(t, 0), new.eval(t, 0));
        }
        // Position and the derivatives the controller feeds forward are
        // continuous at the seam only if the new plan starts from the old
        // state; this one starts from rest, so only position matches.
        assert!((s.position(-1e-9) - s.position(1e-9)).norm() < 1e-6);
        assert_eq!(s.end_time(), new.end_time());
        // Segments that ended before `from` are gone.
        assert!(s.start_time() >= old.start_time() - shift);
        let s2 = splice(&old, shift, 0.0, &new);
        assert!(s2.segments.len() <= 2);
    }

    #[test]
    fn a_plan_from_a_moving_reference_takes_over_without_a_step() {
        use crate::mission::Leg;
        use crate::planner::{plan, PlannerConfig};
        use morphlink_vehicle::Vehicle;
        let v = Vehicle::paper();
        let old = smooth_move(
            0.0,
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(6.0, 0.0, -2.0),
            v.arm.nominal,
            0.0,
            1.0,
        );
        let at = old.end_time() * 0.4; // mid-move: moving, accelerating
        let start = state_at(&old, at);
        assert!(
            start.vel.norm() > 0.3 && start.jerk.norm() > 0.01,
            "{start:?}"
        );
        let leg = |item, to| Leg::straight(item, to, None);
        let legs = [
            leg(1, Vector3::new(4.0, 3.0, -2.5)),
            leg(2, Vector3::new(1.0, 1.0, -1.5)),
        ];
        let cfg = PlannerConfig {
            degree: 9,
            verify_step: 1e-2,
            ..PlannerConfig::default()
        };
        let new = plan(&v, &start, &legs, &cfg).expect("plans from a moving start");
        let s = splice(&old, at, -at, &new.trajectory);
        // Position, velocity, acceleration and jerk (body rates) and the
        // arm are continuous across the take-over.
        let eps = 1e-7;
        for k in 0..4 {
            let (a, b) = (s.eval(-eps, k), s.eval(eps, k));
            for d in 0..4 {
                let tol = 1e-4 * 10f64.powi(k as i32);
                assert!((a[d] - b[d]).abs() < tol, "order {k} dim {d}: {a} vs {b}");
            }
        }
        // And it goes on to the new waypoints.
        assert!((s.position(new.legs[0].t_end) - legs[0].to).norm() < 1e-6);
        assert!((s.position(s.end_time()) - legs[1].to).norm() < 1e-6);
    }

    #[test]
    fn margin_scales_with_the_fc_clock_and_attempts() {
        assert_eq!(margin(0.0, 1.0, 0), MIN_MARGIN_S);
        // A 20 ms first timing takes over 40 ms after its upload.
        assert!(close(margin(0.02, 1.0, 0), 0.04));
        let m = margin(1.0, 4.0, 0);
        assert!(close(m, (1.5 + 0.01) * 4.0), "{m}");
        assert!(close(margin(1.0, 4.0, 2), 16.0 * m));
        // A bad rate estimate falls back to real time.
        assert!(close(margin(1.0, f64::NAN, 0), 1.51));
        assert!(close(margin(1.0, 0.0, 0), 1.51));
        // The re-timing's lead: the old single-plan margin.
        assert!(close(refine_lead(0.0, 1.0), 0.5));
        assert!(close(refine_lead(1.0, 4.0), 1.8 * 4.0));
    }
}
