//! Planner benchmarks (issue 2 §6, issue 13): the paper scenario with its
//! fixed 2 s legs and with automatic timing (fast, and the reference
//! search), `long_corridors.plan`, scaling in the number of legs with fixed
//! and automatic timing, a mid-flight re-plan, and the equality-only
//! baseline. Each iteration is a whole `plan` call: build the QP, solve
//! ("solve, check, add"), build the trajectory and verify it on the 1 ms
//! grid. Each automatic-timing row prints the duration flown next to the
//! reference search's, from the same run (only when that row is selected).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use morphlink::cmd::plan::{load_mission, plan_mission};
use morphlink::mission::{Corridor, Leg};
use morphlink::planner::{plan, PlannerConfig, StartState, TimingMethod};
use morphlink::vehicle::Vehicle;
use nalgebra::Vector3;
use std::hint::black_box;

fn ned(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(y, x, -(z + 1.0))
}

fn leg(item: u16, to: Vector3<f64>, duration: Option<f64>, corridor: Option<Corridor>) -> Leg {
    Leg {
        corridor,
        duration,
        ..Leg::straight(item, to, None)
    }
}

fn paper_legs(duration: Option<f64>) -> Vec<Leg> {
    let c = Corridor {
        half_width: 0.15,
        physical_half_width: 0.20,
        samples: 0,
    };
    [
        ned(5.0, 7.5, 0.8),
        ned(14.0, 4.5, 2.3),
        ned(10.0, 5.0, 4.0),
        ned(4.5, 6.0, 4.5),
        ned(0.0, 0.0, 0.0),
    ]
    .iter()
    .enumerate()
    .map(|(i, &to)| leg(i as u16 + 2, to, duration, (i == 2).then_some(c)))
    .collect()
}

/// A zig-zag of `n` legs of 2–4 m, 2.5 s each (or left to the automatic
/// timing with `duration` `None`); a 0.25 m corridor on every fifth leg
/// when `corridors`.
fn long_mission(n: usize, corridors: bool) -> Vec<Leg> {
    zigzag(n, corridors, Some(2.5))
}

fn zigzag(n: usize, corridors: bool, duration: Option<f64>) -> Vec<Leg> {
    (0..n)
        .map(|k| {
            let k_f = k as f64;
            let to = Vector3::new(
                3.0 * k_f.cos() + 0.5 * k_f,
                2.5 * (1.3 * k_f).sin(),
                -3.0 - (0.7 * k_f).sin(),
            );
            let c = (corridors && k % 5 == 2).then_some(Corridor {
                half_width: 0.25,
                physical_half_width: 0.3,
                samples: 0,
            });
            leg(k as u16 + 1, to, duration, c)
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let v = Vehicle::paper();
    let start = StartState::hover(ned(0.0, 0.0, 0.0), 0.18);
    let paper7 = PlannerConfig {
        degree: 7,
        ignore_dynamics: true,
        ..PlannerConfig::default()
    };
    let paper_default = PlannerConfig {
        ignore_dynamics: true,
        ..PlannerConfig::default()
    };
    let legs2 = paper_legs(Some(2.0));
    c.bench_function("paper_2s_degree7_ignore_dynamics", |b| {
        b.iter(|| plan(&v, &start, black_box(&legs2), &paper7).unwrap())
    });
    c.bench_function("paper_2s_degree11_ignore_dynamics", |b| {
        b.iter(|| plan(&v, &start, black_box(&legs2), &paper_default).unwrap())
    });

    let fast = PlannerConfig {
        timing: TimingMethod::Fast,
        ..PlannerConfig::default()
    };
    let search = PlannerConfig {
        timing: TimingMethod::Search,
        ..PlannerConfig::default()
    };
    let mut g = c.benchmark_group("paper_automatic_timing");
    g.sample_size(10);
    let auto = paper_legs(None);
    let mut shown = false;
    g.bench_function("fast", |b| {
        once(&mut shown, || flown("paper", &v, &start, &auto, true));
        b.iter(|| plan(&v, &start, black_box(&auto), &fast).unwrap())
    });
    g.bench_function("search", |b| {
        b.iter(|| plan(&v, &start, black_box(&auto), &search).unwrap())
    });
    g.finish();

    // The mission file, as `morphlink plan` and the service read it (the
    // search takes seconds here: run once for its duration, not benched).
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/long_corridors.plan");
    let lc = load_mission(std::path::Path::new(path), &v).unwrap();
    let lc_start = StartState::hover(lc.start, v.arm.nominal);
    let mut g = c.benchmark_group("long_corridors_automatic_timing");
    g.sample_size(10);
    let mut shown = false;
    g.bench_function("fast", |b| {
        once(&mut shown, || {
            flown("long_corridors", &v, &lc_start, &lc.legs, true)
        });
        b.iter(|| plan_mission(&v, black_box(&lc), &fast).unwrap())
    });
    g.finish();

    // Mid-flight re-plan: the service plans an upload in flight from the
    // reference state at the take-over time (`service::replan`), here 4 s
    // into the paper plan, flying its legs from the one under way.
    let first = plan(&v, &start, &auto, &fast).unwrap();
    let at = 4.0;
    let k = first.legs.iter().position(|l| l.t_end > at).unwrap();
    let moving = morphlink::service::replan::state_at(&first.trajectory, at);
    let rest = auto[k..].to_vec();
    let mut shown = false;
    c.bench_function("replan_paper_in_flight_fast", |b| {
        once(&mut shown, || {
            flown("re-plan at 4 s", &v, &moving, &rest, true)
        });
        b.iter(|| plan(&v, &moving, black_box(&rest), &fast).unwrap())
    });

    let s0 = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
    let mut g = c.benchmark_group("automatic_timing_corridors_on_a_fifth");
    g.sample_size(10);
    for n in [50, 100, 200] {
        let legs = zigzag(n, true, None);
        // The reference search needs minutes from 100 legs on.
        let mut shown = false;
        g.bench_with_input(BenchmarkId::from_parameter(n), &legs, |b, legs| {
            once(&mut shown, || {
                flown(&format!("{n} legs"), &v, &s0, legs, n <= 50)
            });
            b.iter(|| plan(&v, &s0, black_box(legs), &fast).unwrap())
        });
    }
    g.finish();

    let s0 = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
    let mut g = c.benchmark_group("scaling_corridors_on_a_fifth");
    g.sample_size(10);
    for n in [5, 20, 50, 100, 200] {
        let legs = long_mission(n, true);
        g.bench_with_input(BenchmarkId::from_parameter(n), &legs, |b, legs| {
            b.iter(|| plan(&v, &s0, black_box(legs), &paper_default).unwrap())
        });
    }
    g.finish();

    let mut g = c.benchmark_group("baseline_equality_only");
    g.sample_size(10);
    for n in [5, 20, 50, 100, 200] {
        let legs = long_mission(n, false);
        g.bench_with_input(BenchmarkId::from_parameter(n), &legs, |b, legs| {
            b.iter(|| {
                let p = plan(&v, &s0, black_box(legs), &paper_default).unwrap();
                debug_assert_eq!(p.stats.inequalities, 0);
                p
            })
        });
    }
    g.finish();
}

/// Run `f` the first time only: criterion calls a bench's closure again
/// for each phase, and only for the benches its filter selects.
fn once(done: &mut bool, f: impl FnOnce()) {
    if !*done {
        *done = true;
        f();
    }
}

/// Print the duration the fast timing flies (and the reference search's,
/// with `search`), and how long each took, once.
fn flown(name: &str, v: &Vehicle, start: &StartState, legs: &[Leg], search: bool) {
    let run = |timing| {
        let cfg = PlannerConfig {
            timing,
            ..PlannerConfig::default()
        };
        let t0 = std::time::Instant::now();
        let p = plan(v, start, legs, &cfg).unwrap();
        (p.duration(), p.stats.qp_solves, t0.elapsed().as_secs_f64())
    };
    let (d, solves, wall) = run(TimingMethod::Fast);
    let reference = if search {
        let (ds, ss, ws) = run(TimingMethod::Search);
        format!(
            "search {ds:.3} s ({ss} solves, {ws:.2} s wall), fast/search {:.4}",
            d / ds
        )
    } else {
        "search not run (too slow at this size)".into()
    };
    println!("flown, {name}: fast {d:.3} s ({solves} solves, {wall:.3} s wall); {reference}");
}

criterion_group!(planner, benches);
criterion_main!(planner);
