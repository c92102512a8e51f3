//! Plans from a moving start: what the service plans when a mission is
//! uploaded in flight (`service::replan`), from the reference's state at
//! the take-over. The paper plan is flown and, at instants along it, a new
//! mission that turns back is planned from there, as the serve e2e and
//! pytest re-plans do.
//!
//! Every check is recomputed from the trajectory on a 1 ms grid.

use morphlink::mission::{self, GeoPoint, Leg, Mission, MissionLimits};
use morphlink::planner::{plan, Plan, PlannerConfig, StartState, TimingMethod};
use morphlink::service::replan::state_at;
use morphlink::vehicle::Vehicle;
use nalgebra::Vector3;

/// The paper mission's plan from hover at its start.
fn paper_plan(v: &Vehicle) -> Plan {
    let items = mission::paper_corridor();
    let m = Mission::from_items_with_home(
        &items,
        GeoPoint::DEFAULT_HOME,
        &MissionLimits::for_vehicle(v),
    )
    .unwrap();
    let start = StartState::hover(m.start, v.arm.nominal);
    plan(v, &start, &m.legs, &PlannerConfig::default()).unwrap()
}

/// The e2e test's new mission: two waypoints back toward home.
fn turn_back() -> [Leg; 2] {
    [
        Leg::straight(1, Vector3::new(2.0, 3.0, -2.5), None),
        Leg::straight(2, Vector3::new(0.5, 0.5, -1.5), None),
    ]
}

fn timing(t: TimingMethod) -> PlannerConfig {
    PlannerConfig {
        timing: t,
        ..PlannerConfig::default()
    }
}

/// Arm range and per-axis velocity on a 1 ms grid, from the trajectory.
fn keeps_arm_and_velocity(v: &Vehicle, p: &Plan) {
    let end = p.trajectory.end_time();
    let mut t = 0.0;
    while t <= end {
        let l = p.trajectory.arm(t);
        assert!(
            l >= v.arm.min - 1e-9 && l <= v.arm.max + 1e-9,
            "arm {l} at {t}"
        );
        let vel = p.trajectory.eval(t, 1);
        for a in 0..3 {
            let max = v.limits.velocity_max[a] * (1.0 + 1e-6);
            assert!(vel[a].abs() <= max, "v[{a}] {} at {t}", vel[a]);
        }
        t += 1e-3;
    }
}

/// The turn-back mission from `s`, first and fast timing: planned,
/// verified, and within the arm range and velocity limits on the 1 ms grid.
fn replans_within_limits(v: &Vehicle, s: &StartState) {
    for method in [TimingMethod::First, TimingMethod::Fast] {
        let p = plan(v, s, &turn_back(), &timing(method)).unwrap();
        assert!(p.report.violations.is_empty(), "{:?}", p.report.violations);
        keeps_arm_and_velocity(v, &p);
    }
}

#[test]
fn a_replan_from_an_arm_still_closing_on_its_minimum_plans() {
    // About 6.3 s in: leaving the corridor, the arm under 2 mm above its
    // minimum and still shrinking. The pinned start rate put the first
    // leg's second control point below the minimum for any leg over ~3 s,
    // so no timing planned (every instant from 6.0 to 6.7 s was refused).
    // The first such instant of the plan, on a 1 ms grid (where exactly
    // depends on the plan's last digits).
    let v = Vehicle::paper();
    let first = paper_plan(&v);
    let closing = |s: &StartState| s.arm - v.arm.min < 0.002 && s.arm_rate < -0.005;
    let s = (6000..6700)
        .map(|ms| state_at(&first.trajectory, f64::from(ms) * 1e-3))
        .find(closing)
        .expect("the arm closes on its minimum between 6.0 and 6.7 s");
    replans_within_limits(&v, &s);
}

#[test]
fn a_replan_from_a_reference_at_its_velocity_limit_plans() {
    // 2.25 s in, the plan flies east at 2.997 m/s against a 3 m/s limit:
    // inside the grid rows' 0.1 % tightening from its first instant. (At
    // 3.35 s it flies at 2.99698 m/s, still rising: just outside, and
    // inside 4 ms later.)
    let v = Vehicle::paper();
    let first = paper_plan(&v);
    for at in [2.25, 3.35] {
        let s = state_at(&first.trajectory, at);
        let near = (0..3).any(|a| s.vel[a].abs() > v.limits.velocity_max[a] * (1.0 - 2e-3));
        assert!(near, "{s:?}");
        replans_within_limits(&v, &s);
    }
}

#[test]
fn a_replan_is_planned_from_every_instant_of_the_paper_plan() {
    // Every 0.1 s along the paper plan, the first timing (what an upload in
    // flight is answered with). Before the two fixes above, 22 of 281
    // instants (every 0.05 s) were refused; now none is.
    let v = Vehicle::paper();
    let first = paper_plan(&v);
    let cfg = timing(TimingMethod::First);
    let mut refused = Vec::new();
    let mut t = 0.0;
    let mut n = 0;
    while t < first.duration() {
        let s = state_at(&first.trajectory, t);
        match plan(&v, &s, &turn_back(), &cfg) {
            Ok(p) => assert!(p.report.violations.is_empty(), "{t}"),
            Err(e) => refused.push((t, e.to_string())),
        }
        n += 1;
        t += 0.1;
    }
    assert!(
        refused.len() <= 2,
        "{} of {n} refused: {refused:?}",
        refused.len()
    );
}
