//! Rests the planner does not plan: a hover at the mission's start before
//! its first leg (NAV_LOITER_TIME right after the take-off), and the whole
//! "plan" of a take-off-only mission (take off, hover, then its ending).
//!
//! Both are stationary segments at the start point, so the service flies
//! them like any plan: the reference holds the point, the mission's ending
//! (hover, land, RTL) follows when it ends.

use crate::planner::trajectory::{Segment, Trajectory};
use crate::planner::{FeasibilityReport, Plan, PlanStats, StartState};
use morphlink_vehicle::Vehicle;

/// Shortest stationary plan, s: a take-off-only mission without a loiter
/// still has a plan to enter (and its ending to reach) once at the point.
pub const MIN_REST_S: f64 = 0.1;

/// A constant segment at `start` from `t0` for `duration` s.
fn still(start: &StartState, t0: f64, duration: f64, degree: usize) -> Segment {
    let p = start.pos;
    let value = [p.x, p.y, p.z, start.arm];
    Segment {
        t0,
        duration,
        control: std::array::from_fn(|d| vec![value[d]; degree + 1]),
    }
}

/// The plan of a mission with no leg: `hold` s (at least [`MIN_REST_S`])
/// of hover at `start`, which must be at rest.
pub fn hover_plan(vehicle: &Vehicle, start: &StartState, hold: f64) -> Plan {
    let w = vehicle.hover_speed();
    Plan {
        trajectory: Trajectory {
            segments: vec![still(start, 0.0, hold.max(MIN_REST_S), 1)],
            yaw: 0.0,
        },
        legs: Vec::new(),
        report: FeasibilityReport {
            max_speed: [0.0; 3],
            max_accel: [0.0; 3],
            max_tilt: 0.0,
            thrust_range: (vehicle.weight(), vehicle.weight()),
            motor_speed_range: (w, w),
            arm_range: (start.arm, start.arm),
            max_arm_rate: 0.0,
            corridors: Vec::new(),
            violations: Vec::new(),
        },
        stats: PlanStats {
            plan_time_ms: 0.0,
            solve_time_ms: 0.0,
            qp_solves: 0,
            variables: 0,
            equalities: 0,
            inequalities: 0,
        },
        qp: None,
    }
}

/// `plan` (which starts at rest) after `hold` s of hover at its start:
/// every time in it moves `hold` later.
pub fn rest_first(mut plan: Plan, hold: f64) -> Plan {
    if hold <= 0.0 {
        return plan;
    }
    let Some(first) = plan.trajectory.segments.first() else {
        return plan;
    };
    let p = plan.trajectory.position(first.t0);
    let start = StartState::hover(p, plan.trajectory.arm(first.t0));
    let rest = still(&start, 0.0, hold, first.degree());
    for s in &mut plan.trajectory.segments {
        s.t0 += hold;
    }
    for l in &mut plan.legs {
        l.t_start += hold;
        l.t_end += hold;
    }
    plan.trajectory.segments.insert(0, rest);
    plan
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::Leg;
    use crate::planner::{self, PlannerConfig};
    use nalgebra::Vector3;

    #[test]
    fn a_hover_plan_holds_its_point_for_its_time() {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(1.0, 2.0, -3.0), 0.15);
        let p = hover_plan(&v, &s, 4.0);
        assert_eq!(p.duration(), 4.0);
        for t in [0.0, 1.7, 4.0] {
            assert_eq!(p.trajectory.position(t), s.pos);
            assert_eq!(p.trajectory.arm(t), 0.15);
            assert_eq!(p.trajectory.eval(t, 1).norm(), 0.0);
        }
        assert_eq!(hover_plan(&v, &s, 0.0).duration(), MIN_REST_S);
    }

    #[test]
    fn a_rest_first_delays_the_plan_unchanged() {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -1.0), v.arm.nominal);
        let leg = Leg::straight(2, Vector3::new(3.0, 0.0, -1.0), None);
        let plan = planner::plan(&v, &s, &[leg], &PlannerConfig::default()).unwrap();
        let later = rest_first(plan.clone(), 2.5);
        assert!((later.duration() - plan.duration() - 2.5).abs() < 1e-12);
        assert_eq!(later.legs[0].t_start, 2.5);
        for t in [0.0, 1.0, 2.5] {
            assert_eq!(later.trajectory.position(t), s.pos);
        }
        for t in [0.3, 1.1, plan.duration()] {
            let (a, b) = (
                plan.trajectory.eval(t, 0),
                later.trajectory.eval(t + 2.5, 0),
            );
            assert!((a - b).norm() < 1e-9, "{t}");
        }
    }
}
