//! The seed paper's scenario (§4.1) through the planner (issue 2 §5), plus
//! random missions and bad inputs.
//!
//! Every check below recomputes what it asserts from the trajectory itself
//! (and the flatness map) on a 1 ms grid, independently of the planner's own
//! verification report.

use morphlink::mission::{Corridor, Leg};
use morphlink::planner::{
    plan, CorridorMode, Limit, Plan, PlanError, PlannerConfig, StartState, TimingMethod,
};
use morphlink::vehicle::{FlatState, Vehicle};
use nalgebra::Vector3;
use proptest::prelude::*;

/// Paper (x, y, z) → NED: north = y, east = x, down = −(z + 1).
fn ned(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(y, x, -(z + 1.0))
}

fn p0() -> Vector3<f64> {
    ned(0.0, 0.0, 0.0)
}

/// The corridor of the paper: δ = 0.15 m, D = 0.20 m.
fn paper_corridor(samples: u32) -> Corridor {
    Corridor {
        half_width: 0.15,
        physical_half_width: 0.20,
        samples,
    }
}

/// Index of the corridor leg (P2 → P3).
const CORRIDOR_LEG: usize = 2;

fn leg(item: u16, to: Vector3<f64>, duration: Option<f64>) -> Leg {
    Leg {
        duration,
        ..Leg::straight(item, to, None)
    }
}

/// P0 → P1 → P2 →(corridor) P3 → P4 → P0, as a mission file would give
/// them (items: 0 home, 1 take-off, 2 P1, 3 P2, 4 corridor, 5 P3, 6 P4, 7 P0).
fn paper_legs(duration: Option<f64>, corridor: Option<Corridor>) -> Vec<Leg> {
    let pts = [
        (2, ned(5.0, 7.5, 0.8)),
        (3, ned(14.0, 4.5, 2.3)),
        (5, ned(10.0, 5.0, 4.0)),
        (6, ned(4.5, 6.0, 4.5)),
        (7, p0()),
    ];
    pts.iter()
        .enumerate()
        .map(|(i, &(item, to))| Leg {
            corridor: if i == CORRIDOR_LEG { corridor } else { None },
            ..leg(item, to, duration)
        })
        .collect()
}

fn start() -> StartState {
    StartState::hover(p0(), 0.18)
}

/// The paper's problem: 2 s legs, degree 7, dynamics only reported.
fn paper_cfg(corridor: CorridorMode) -> PlannerConfig {
    PlannerConfig {
        degree: 7,
        ignore_dynamics: true,
        corridor,
        ..PlannerConfig::default()
    }
}

fn grid(p: &Plan) -> impl Iterator<Item = f64> + '_ {
    let n = (p.duration() / 1e-3).round() as usize;
    (0..=n).map(|j| (j as f64 * 1e-3).min(p.duration()))
}

/// max over the corridor leg's 1 ms grid of |offset_axis| + l − δ, and the
/// number of grid points where it is positive.
fn corridor_excess(p: &Plan, leg: usize) -> (f64, usize) {
    let lp = &p.legs[leg];
    let c = lp.corridor.expect("a corridor leg");
    let e = (lp.to - lp.from).normalize();
    let mut worst = f64::NEG_INFINITY;
    let mut count = 0;
    for t in grid(p).filter(|&t| t >= lp.t_start && t <= lp.t_end) {
        let rel = p.trajectory.position(t) - lp.from;
        let d = rel - rel.dot(&e) * e;
        let l = p.trajectory.arm(t);
        for a in 0..3 {
            let x = d[a].abs() + l - c.half_width;
            worst = worst.max(x);
            if x > 0.0 {
                count += 1;
            }
        }
    }
    (worst, count)
}

fn assert_waypoints_and_continuity(p: &Plan, start: &StartState) {
    assert!((p.trajectory.position(0.0) - start.pos).norm() < 1e-6);
    for lp in &p.legs {
        let at =
            p.trajectory.segments[p.trajectory.segment_index(lp.t_end - 1e-9)].eval(lp.t_end, 0);
        let r = Vector3::new(at[0], at[1], at[2]);
        assert!(
            (r - lp.to).norm() < 1e-6,
            "waypoint {} missed by {}",
            lp.item,
            (r - lp.to).norm()
        );
    }
    let segs = &p.trajectory.segments;
    for w in segs.windows(2) {
        let t = w[1].t0;
        for k in 0..=4 {
            let a = w[0].eval(t, k);
            let b = w[1].eval(t, k);
            for d in 0..4 {
                let tol = 1e-6 * a[d].abs().max(b[d].abs()).max(1.0);
                assert!(
                    (a[d] - b[d]).abs() <= tol,
                    "derivative {k} of dim {d} jumps at t = {t}: {} vs {}",
                    a[d],
                    b[d]
                );
            }
        }
    }
}

#[test]
fn paper_2s_meets_waypoints_and_is_smooth() {
    let v = Vehicle::paper();
    let p = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), Some(paper_corridor(0))),
        &paper_cfg(CorridorMode::ControlPoints),
    )
    .unwrap();
    assert_eq!(p.legs.len(), 5);
    assert!((p.duration() - 10.0).abs() < 1e-12);
    assert_waypoints_and_continuity(&p, &start());
    // Ends in hover.
    let end = p.duration();
    for k in 1..=4 {
        assert!(
            p.trajectory.segments[4]
                .eval(end, k)
                .fixed_rows::<3>(0)
                .norm()
                < 1e-6
        );
    }
}

#[test]
fn paper_2s_arm_follows_the_seed_figure() {
    let v = Vehicle::paper();
    let p = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), Some(paper_corridor(0))),
        &paper_cfg(CorridorMode::ControlPoints),
    )
    .unwrap();
    let arm = |t: f64| p.trajectory.arm(t);
    assert!((arm(0.0) - 0.18).abs() < 1e-9);
    // Seed Fig. 5: 0.18 → 0.14–0.16 at 2 s → 0.11 by ~4 s → held through
    // the corridor (4–6 s).
    assert!((arm(2.0) - 0.157).abs() < 0.003, "arm at 2 s: {}", arm(2.0));
    assert!((arm(4.0) - 0.111).abs() < 0.002, "arm at 4 s: {}", arm(4.0));
    for t in [4.5, 5.0, 5.5, 6.0] {
        assert!(arm(t) < 0.115, "arm at {t} s: {}", arm(t));
    }
    // The plan is dynamically infeasible: reported, not refused.
    assert!(p.report.max_tilt.to_degrees() > 70.0);
    assert!(p.report.violations.iter().any(|x| x.limit == Limit::Tilt));
    assert!(p.report.violations.iter().all(|x| x.limit.is_dynamic()));
}

#[test]
fn corridor_holds_on_the_grid_for_every_h() {
    let v = Vehicle::paper();
    let mut modes = vec![CorridorMode::ControlPoints];
    modes.extend([1, 2, 3, 5, 8, 30].map(CorridorMode::Samples));
    for mode in modes {
        let p = plan(
            &v,
            &start(),
            &paper_legs(Some(2.0), Some(paper_corridor(0))),
            &paper_cfg(mode),
        )
        .unwrap();
        let (worst, count) = corridor_excess(&p, CORRIDOR_LEG);
        assert_eq!(
            count, 0,
            "{mode:?}: {count} grid points over δ, worst by {worst}"
        );
        assert_eq!(p.report.corridors.len(), 1);
        assert_eq!(p.report.corridors[0].violations, 0);
        assert!(p.report.corridors[0].min_margin >= 0.0);
        let clearance = p.min_clearance().unwrap();
        assert!((clearance - (p.report.corridors[0].min_margin + 0.05)).abs() < 1e-12);
        // Arm: starts at 0.18, has shrunk below δ before the entrance, and
        // never leaves [0.11, 0.18].
        let entrance = p.legs[CORRIDOR_LEG].t_start;
        assert!((p.trajectory.arm(0.0) - 0.18).abs() < 1e-9);
        assert!(p.trajectory.arm(entrance) < 0.15, "{mode:?}");
        for t in grid(&p) {
            let l = p.trajectory.arm(t);
            assert!(
                (0.11 - 1e-9..=0.18 + 1e-9).contains(&l),
                "{mode:?}: arm {l} at {t}"
            );
        }
    }
}

#[test]
fn paper_2s_without_the_flag_is_refused_for_tilt_and_thrust() {
    let v = Vehicle::paper();
    let cfg = PlannerConfig {
        ignore_dynamics: false,
        ..paper_cfg(CorridorMode::ControlPoints)
    };
    let err = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), Some(paper_corridor(0))),
        &cfg,
    )
    .unwrap_err();
    let msg = err.to_string();
    let PlanError::LimitsExceeded { violations, .. } = &err else {
        panic!("expected a limits refusal, got {msg}");
    };
    let tilt = violations
        .iter()
        .filter(|x| x.limit == Limit::Tilt)
        .map(|x| x.value)
        .fold(0.0, f64::max);
    let thrust = violations
        .iter()
        .filter(|x| x.limit == Limit::Thrust)
        .map(|x| x.value)
        .fold(0.0, f64::max);
    assert!(
        (70f64..80.0).contains(&tilt.to_degrees()),
        "tilt {}",
        tilt.to_degrees()
    );
    assert!(
        (1.7..2.0).contains(&(thrust / v.weight())),
        "thrust {} mg",
        thrust / v.weight()
    );
    assert_eq!(violations[0].limit, Limit::Tilt, "{msg}");
    assert!(msg.starts_with("leg "), "{msg}");
    assert!(
        msg.contains("tilt") && msg.contains("thrust") && msg.contains("mg"),
        "{msg}"
    );
    assert!(msg.contains("needs slower timing"), "{msg}");
    println!("refusal: {msg}");
}

/// Every limit of the vehicle, recomputed through the flatness map.
fn assert_every_limit_holds(v: &Vehicle, p: &Plan) {
    let (tmin, tmax) = v.thrust_range();
    let (wmin, wmax) = v.speed_range();
    for t in grid(p) {
        let f = p.trajectory.flat_output(t);
        let st = FlatState::from_flat(v, &f).unwrap();
        assert!(
            st.tilt() <= v.limits.tilt_max + 1e-9,
            "tilt {} at {t}",
            st.tilt()
        );
        assert!(
            st.thrust >= tmin && st.thrust <= tmax,
            "thrust {} at {t}",
            st.thrust
        );
        for w in st.motor_speed.iter() {
            assert!(*w >= wmin && *w <= wmax, "motor {w} at {t}");
        }
        for a in 0..3 {
            assert!(
                f.pos[1][a].abs() <= v.limits.velocity_max[a] * (1.0 + 1e-6),
                "v{a} {} at {t}",
                f.pos[1][a]
            );
            assert!(
                f.pos[2][a].abs() <= v.limits.acceleration_max[a] * (1.0 + 1e-6),
                "a{a} {} at {t}",
                f.pos[2][a]
            );
        }
        let l = f.arm[0];
        assert!((v.arm.min - 1e-9..=v.arm.max + 1e-9).contains(&l));
        assert!(f.arm[1].abs() <= v.arm.rate_max * (1.0 + 1e-6));
    }
}

#[test]
fn automatic_timing_keeps_every_limit_and_beats_uniform_stretching() {
    let v = Vehicle::paper();
    let p = plan(
        &v,
        &start(),
        &paper_legs(None, Some(paper_corridor(0))),
        &PlannerConfig::default(),
    )
    .unwrap();
    println!(
        "automatic timing: total {:.3} s, legs {:?}, {} QP solves, {:.1} ms",
        p.duration(),
        p.legs
            .iter()
            .map(|l| l.t_end - l.t_start)
            .collect::<Vec<_>>(),
        p.stats.qp_solves,
        p.stats.plan_time_ms
    );
    assert!(p.report.violations.is_empty(), "{:?}", p.report.violations);
    assert_every_limit_holds(&v, &p);
    assert_eq!(corridor_excess(&p, CORRIDOR_LEG).1, 0);
    assert_waypoints_and_continuity(&p, &start());
    assert!(p.duration() < 15.5, "total {} s", p.duration());
}

#[test]
fn without_a_corridor_the_arm_stays_nominal() {
    let v = Vehicle::paper();
    let fixed = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), None),
        &paper_cfg(CorridorMode::ControlPoints),
    )
    .unwrap();
    let auto = plan(
        &v,
        &start(),
        &paper_legs(None, None),
        &PlannerConfig::default(),
    )
    .unwrap();
    for p in [&fixed, &auto] {
        assert!(p.report.corridors.is_empty() && p.min_clearance().is_none());
        for t in grid(p) {
            assert!(
                (p.trajectory.arm(t) - 0.18).abs() <= 1e-9,
                "arm {} at {t}",
                p.trajectory.arm(t)
            );
        }
    }
}

#[test]
fn a_corridor_narrower_than_the_shortest_arm_is_refused_naming_its_leg() {
    let v = Vehicle::paper();
    let narrow = Corridor {
        half_width: 0.10,
        physical_half_width: 0.12,
        samples: 0,
    };
    let err = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), Some(narrow)),
        &paper_cfg(CorridorMode::ControlPoints),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            PlanError::CorridorTooNarrow {
                leg: CORRIDOR_LEG,
                item: 5,
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("leg 3 (item 5)") && msg.contains("0.100"),
        "{msg}"
    );
}

#[test]
fn holds_are_flown_at_rest_and_arm_lengths_at_waypoints_are_met() {
    let v = Vehicle::paper();
    let mut legs = paper_legs(Some(3.0), Some(paper_corridor(0)));
    legs[0].hold = 1.5;
    legs[3].arm_at_end = Some(0.16);
    let cfg = PlannerConfig {
        ignore_dynamics: true,
        ..PlannerConfig::default()
    };
    let p = plan(&v, &start(), &legs, &cfg).unwrap();
    assert!((p.duration() - 16.5).abs() < 1e-12);
    let (a, b) = (p.legs[0].t_end, p.legs[1].t_start);
    assert!((b - a - 1.5).abs() < 1e-12);
    for t in [a, a + 0.7, b] {
        assert!(
            p.trajectory.eval(t, 1).norm() < 1e-6,
            "moving during the hold at {t}"
        );
        assert!((p.trajectory.position(t) - legs[0].to).norm() < 1e-6);
    }
    assert!((p.trajectory.arm(p.legs[3].t_end) - 0.16).abs() < 1e-6);
    assert_waypoints_and_continuity(&p, &start());
    assert_eq!(corridor_excess(&p, CORRIDOR_LEG).1, 0);

    // Degree 7 cannot fly a leg from rest to rest with snap continuity.
    let mut legs = paper_legs(Some(3.0), None);
    legs[3].hold = 1.0;
    let e = plan(&v, &start(), &legs, &paper_cfg(CorridorMode::ControlPoints)).unwrap_err();
    assert!(matches!(e, PlanError::BadLeg { leg: 4, .. }), "{e}");
    assert!(e.to_string().contains("degree ≥ 9"), "{e}");
}

#[test]
fn exported_qp_is_the_problem_solved() {
    let v = Vehicle::paper();
    let cfg = PlannerConfig {
        export_qp: true,
        ..paper_cfg(CorridorMode::ControlPoints)
    };
    let p = plan(
        &v,
        &start(),
        &paper_legs(Some(2.0), Some(paper_corridor(0))),
        &cfg,
    )
    .unwrap();
    let qp = p.qp.as_ref().expect("exported");
    assert_eq!(qp.n, p.stats.variables);
    assert_eq!(qp.cones.zero, p.stats.equalities);
    assert_eq!(qp.cones.nonneg, p.stats.inequalities);
    assert_eq!(qp.m, qp.b.len());
    assert!(qp.max_violation(&qp.x) < 1e-6);
    // x holds the trajectory's control points, leg-major.
    let np1 = cfg.degree + 1;
    assert!((qp.x[3 * np1] - 0.18).abs() < 1e-9);
    assert!(qp.objective(&qp.x).is_finite());
}

#[test]
fn bad_inputs_are_errors() {
    let v = Vehicle::paper();
    let cfg = paper_cfg(CorridorMode::ControlPoints);
    assert_eq!(
        plan(&v, &start(), &[], &cfg).unwrap_err(),
        PlanError::NoLegs
    );
    let mut legs = paper_legs(Some(2.0), None);
    legs[1].to = legs[0].to;
    let e = plan(&v, &start(), &legs, &cfg).unwrap_err();
    assert!(
        matches!(
            e,
            PlanError::BadLeg {
                leg: 1,
                item: 3,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("zero-length"), "{e}");
    let mut legs = paper_legs(Some(2.0), None);
    legs[2].duration = Some(-1.0);
    assert!(matches!(
        plan(&v, &start(), &legs, &cfg),
        Err(PlanError::BadLeg { leg: 2, .. })
    ));
    let mut s = start();
    s.arm = 0.3;
    assert!(matches!(
        plan(&v, &s, &paper_legs(Some(2.0), None), &cfg),
        Err(PlanError::BadStart(_))
    ));
    let bad = PlannerConfig {
        degree: 3,
        ..cfg.clone()
    };
    assert!(matches!(
        plan(&v, &start(), &paper_legs(Some(2.0), None), &bad),
        Err(PlanError::BadConfig(_))
    ));
}

fn arb_f64_or_bad() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -20.0..20.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(0.0),
        1 => Just(-1.0),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Random missions in a box with corridors wide enough: every plan keeps
    /// the waypoints, continuity, arm range and corridors on the 1 ms grid.
    #[test]
    fn random_feasible_missions_verify(
        pts in prop::collection::vec((-4.0..4.0f64, -4.0..4.0f64, -1.5..1.5f64), 2..5),
        widths in prop::collection::vec(prop::option::weighted(0.4, 0.25..0.45f64), 5),
        durations in prop::collection::vec(1.5..3.5f64, 5),
    ) {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
        let mut from = s.pos;
        let mut legs = Vec::new();
        for (i, &(n, e, d)) in pts.iter().enumerate() {
            let to = Vector3::new(n, e, d - 3.0);
            prop_assume!((to - from).norm() > 0.5);
            from = to;
            legs.push(Leg {
                corridor: widths[i].map(|w| Corridor { half_width: w, physical_half_width: w + 0.05, samples: 0 }),
                ..leg(i as u16 + 1, to, Some(durations[i]))
            });
        }
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        let p = plan(&v, &s, &legs, &cfg).unwrap();
        assert_waypoints_and_continuity(&p, &s);
        prop_assert!(p.report.violations.iter().all(|x| x.limit.is_dynamic()), "{:?}", p.report.violations);
        for (i, l) in p.legs.iter().enumerate() {
            if l.corridor.is_some() {
                prop_assert_eq!(corridor_excess(&p, i).1, 0);
            }
        }
        for t in grid(&p) {
            let l = p.trajectory.arm(t);
            prop_assert!((0.11 - 1e-9..=0.18 + 1e-9).contains(&l));
        }
    }

    /// Garbage in: an error, never a panic.
    #[test]
    fn random_bad_inputs_never_panic(
        coords in prop::collection::vec((arb_f64_or_bad(), arb_f64_or_bad(), arb_f64_or_bad()), 1..4),
        duration in arb_f64_or_bad(),
        width in prop::option::of(arb_f64_or_bad()),
        hold in arb_f64_or_bad(),
        arm in arb_f64_or_bad(),
    ) {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -1.0), if arm.is_finite() { 0.18 } else { arm });
        let legs: Vec<Leg> = coords.iter().enumerate().map(|(i, &(n, e, d))| Leg {
            hold,
            corridor: width.map(|w| Corridor { half_width: w, physical_half_width: 0.0, samples: 0 }),
            arm_at_end: Some(arm).filter(|a| !a.is_finite()),
            ..leg(i as u16, Vector3::new(n, e, d), Some(duration))
        }).collect();
        let cfg = paper_cfg(CorridorMode::ControlPoints);
        if let Ok(p) = plan(&v, &s, &legs, &cfg) {
            // Whatever was accepted must be a real plan.
            prop_assert!(p.duration().is_finite() && p.duration() > 0.0);
            prop_assert!(p.trajectory.segments.iter().all(|g| g.control.iter().flatten().all(|c| c.is_finite())));
        }
    }
}

#[test]
fn a_plan_from_hover_starts_without_a_body_rate_step() {
    // Jerk maps to the body rates through flatness: a vehicle at rest must
    // be asked for zero rates at t = 0, or the attitude loop starts behind.
    let v = Vehicle::paper();
    let p = plan(
        &v,
        &start(),
        &paper_legs(None, Some(paper_corridor(0))),
        &PlannerConfig::default(),
    )
    .unwrap();
    let t0 = p.trajectory.start_time();
    let jerk = p.trajectory.eval(t0, 3);
    assert!(jerk.fixed_rows::<3>(0).norm() < 1e-6, "start jerk {jerk}");
    let st = FlatState::from_flat(&v, &p.trajectory.flat_output(t0)).unwrap();
    assert!(
        st.body_rate.norm() < 1e-6,
        "start body rate {}",
        st.body_rate
    );
    let bad = StartState {
        jerk: Vector3::new(f64::NAN, 0.0, 0.0),
        ..start()
    };
    assert!(matches!(
        plan(
            &v,
            &bad,
            &paper_legs(Some(2.0), None),
            &paper_cfg(CorridorMode::ControlPoints)
        ),
        Err(PlanError::BadStart(_))
    ));
}

/// Every mission file in `mission/` that leaves some leg duration to the
/// planner, loaded as `morphlink plan` loads it.
fn automatically_timed_missions(v: &Vehicle) -> Vec<(String, morphlink::mission::Mission)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("mission");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "plan" || e == "waypoints")
        })
        .collect();
    files.sort();
    let out: Vec<_> = files
        .iter()
        .filter_map(|f| {
            let m = morphlink::cmd::plan::load_mission(f, v).ok()?;
            m.legs
                .iter()
                .any(|l| l.duration.is_none())
                .then(|| (f.display().to_string(), m))
        })
        .collect();
    assert!(
        out.iter().any(|(f, _)| f.ends_with("paper_corridor.plan")),
        "{out:?}"
    );
    out
}

fn with_timing(timing: TimingMethod) -> PlannerConfig {
    PlannerConfig {
        timing,
        ..PlannerConfig::default()
    }
}

/// The fast timing, then the search, on one mission: total durations.
fn fast_and_search(v: &Vehicle, m: &morphlink::mission::Mission) -> (Plan, Plan) {
    let plan_with = |t| morphlink::cmd::plan::plan_mission(v, m, &with_timing(t)).unwrap();
    (
        plan_with(TimingMethod::Fast),
        plan_with(TimingMethod::Search),
    )
}

#[test]
fn fast_timing_keeps_every_limit_on_every_mission_file() {
    let v = Vehicle::paper();
    for (file, m) in automatically_timed_missions(&v) {
        let p = morphlink::cmd::plan::plan_mission(&v, &m, &with_timing(TimingMethod::Fast))
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(
            p.report.violations.is_empty(),
            "{file}: {:?}",
            p.report.violations
        );
        assert_every_limit_holds(&v, &p);
        for (i, lp) in p.legs.iter().enumerate() {
            if lp.corridor.is_some() {
                assert_eq!(corridor_excess(&p, i).1, 0, "{file}: corridor leg {i}");
            }
        }
        let start = StartState::hover(m.start, v.arm.nominal);
        assert_waypoints_and_continuity(&p, &start);
        println!("{file}: fast timing {:.3} s", p.duration());
    }
}

/// The first timing (what the service answers an upload with before it
/// improves it) keeps every limit on every mission file, in fewer solves
/// than the fast timing, and is never shorter than the fast timing's.
#[test]
fn first_timing_keeps_every_limit_in_fewer_solves_than_the_fast_one() {
    let v = Vehicle::paper();
    for (file, m) in automatically_timed_missions(&v) {
        let plan_with = |t| {
            morphlink::cmd::plan::plan_mission(&v, &m, &with_timing(t))
                .unwrap_or_else(|e| panic!("{file} ({t}): {e}"))
        };
        let (first, fast) = (
            plan_with(TimingMethod::First),
            plan_with(TimingMethod::Fast),
        );
        assert!(
            first.report.violations.is_empty(),
            "{file}: {:?}",
            first.report.violations
        );
        assert_every_limit_holds(&v, &first);
        let start = StartState::hover(m.start, v.arm.nominal);
        assert_waypoints_and_continuity(&first, &start);
        println!(
            "{file}: first {:.3} s ({} solves), fast {:.3} s ({} solves)",
            first.duration(),
            first.stats.qp_solves,
            fast.duration(),
            fast.stats.qp_solves
        );
        assert!(first.stats.qp_solves < fast.stats.qp_solves, "{file}");
        assert!(first.duration() >= fast.duration() - 1e-9, "{file}");
    }
}

/// A progress callback that says stop ends every automatic timing after
/// that trial, with `Cancelled` (the service stops an improvement whose
/// plan was replaced).
#[test]
fn a_progress_that_says_stop_cancels_the_automatic_timing() {
    use std::ops::ControlFlow;
    let v = Vehicle::paper();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/paper_corridor.plan");
    let m = morphlink::cmd::plan::load_mission(std::path::Path::new(path), &v).unwrap();
    for timing in [
        TimingMethod::Fast,
        TimingMethod::Search,
        TimingMethod::First,
    ] {
        let mut calls = 0;
        let res = morphlink::cmd::plan::plan_mission_with_progress(
            &v,
            &m,
            &with_timing(timing),
            &mut |_| {
                calls += 1;
                ControlFlow::Break(())
            },
        );
        assert!(
            matches!(res, Err(morphlink::planner::PlanError::Cancelled)),
            "{timing}: {:?}",
            res.map(|p| p.duration())
        );
        assert_eq!(calls, 1, "{timing}");
    }
}

/// Issue 13's quality bar on the paper mission as its file gives it: the
/// default (fast) timing flies it no longer than the search did when it was
/// the only method, in fewer QP solves.
#[test]
fn fast_timing_flies_the_paper_mission_no_slower_than_the_search() {
    // The paper mission as its file gives it; the search found 14.843 s
    // when it was the only method (issue 13).
    let v = Vehicle::paper();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/paper_corridor.plan");
    let m = morphlink::cmd::plan::load_mission(std::path::Path::new(path), &v).unwrap();
    let (fast, search) = fast_and_search(&v, &m);
    println!(
        "paper: fast {:.3} s ({} solves), search {:.3} s ({} solves)",
        fast.duration(),
        fast.stats.qp_solves,
        search.duration(),
        search.stats.qp_solves
    );
    assert!(fast.duration() <= 14.843, "fast {:.3} s", fast.duration());
    assert!(fast.duration() <= search.duration() * 1.02);
    assert!(fast.stats.qp_solves < search.stats.qp_solves);
}

/// The search takes seconds on the longer files: run with `--ignored`.
#[test]
#[ignore]
fn fast_timing_is_within_2_percent_of_the_search_on_every_mission_file() {
    let v = Vehicle::paper();
    for (file, m) in automatically_timed_missions(&v) {
        let (fast, search) = fast_and_search(&v, &m);
        println!(
            "{file}: fast {:.3} s ({} solves), search {:.3} s ({} solves)",
            fast.duration(),
            fast.stats.qp_solves,
            search.duration(),
            search.stats.qp_solves
        );
        assert!(
            fast.duration() <= search.duration() * 1.02,
            "{file}: fast {:.3} s, search {:.3} s",
            fast.duration(),
            search.duration()
        );
    }
}

/// A mid-flight re-plan (the service plans an upload from the reference
/// state at the take-over time, here 4 s into the paper plan, flying its
/// legs from the one under way): the fast timing flies it within 2 % of
/// the search, as it does a plan from rest.
#[test]
fn a_mid_flight_replan_is_timed_within_2_percent_of_the_search() {
    let v = Vehicle::paper();
    let legs = paper_legs(None, Some(paper_corridor(0)));
    let first = plan(&v, &start(), &legs, &PlannerConfig::default()).unwrap();
    let at = 4.0;
    let k = first.legs.iter().position(|l| l.t_end > at).unwrap();
    let moving = morphlink::service::replan::state_at(&first.trajectory, at);
    let rest = &legs[k..];
    let fast = plan(&v, &moving, rest, &with_timing(TimingMethod::Fast)).unwrap();
    let search = plan(&v, &moving, rest, &with_timing(TimingMethod::Search)).unwrap();
    println!(
        "re-plan at {at} s: fast {:.3} s ({} solves), search {:.3} s ({} solves)",
        fast.duration(),
        fast.stats.qp_solves,
        search.duration(),
        search.stats.qp_solves
    );
    assert!(
        fast.report.violations.is_empty(),
        "{:?}",
        fast.report.violations
    );
    assert!(
        fast.duration() <= 1.02 * search.duration(),
        "fast {:.3} s, search {:.3} s",
        fast.duration(),
        search.duration()
    );
}
