//! Planner benchmarks (issue 2 §6): the paper scenario with its fixed 2 s
//! legs and with automatic timing, scaling in the number of legs, and the
//! equality-only baseline. Each iteration is a whole `plan` call: build the
//! QP, solve ("solve, check, add"), build the trajectory and verify it on
//! the 1 ms grid.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use morphlink::mission::{Corridor, Leg};
use morphlink::planner::{plan, PlannerConfig, StartState};
use morphlink::vehicle::Vehicle;
use nalgebra::Vector3;
use std::hint::black_box;

fn ned(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(y, x, -(z + 1.0))
}

fn leg(item: u16, to: Vector3<f64>, duration: Option<f64>, corridor: Option<Corridor>) -> Leg {
    Leg {
        item,
        to,
        hold: 0.0,
        yaw: None,
        corridor,
        duration,
        arm_at_end: None,
        speed: None,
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

/// A zig-zag of `n` legs of 2–4 m, 2.5 s each; a 0.25 m corridor on every
/// fifth leg when `corridors`.
fn long_mission(n: usize, corridors: bool) -> Vec<Leg> {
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
            leg(k as u16 + 1, to, Some(2.5), c)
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

    let mut g = c.benchmark_group("paper_automatic_timing");
    g.sample_size(10);
    let auto = paper_legs(None);
    let cfg = PlannerConfig::default();
    g.bench_function("degree11", |b| {
        b.iter(|| plan(&v, &start, black_box(&auto), &cfg).unwrap())
    });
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

criterion_group!(planner, benches);
criterion_main!(planner);
