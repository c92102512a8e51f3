//! MPC step costs: one position-MPC step (gradient + constraint right-hand
//! side + QP), one attitude-MPC step (LPV rebuild of B(l), H, M and its
//! factor, then the same), the unconstrained gain step as the floor, the
//! same QP in Clarabel, and a whole 10 s closed-loop flight on the plant.

use criterion::{criterion_group, criterion_main, Criterion};
use morphlink::control::mpc::{AugmentedMpc, MoveBounds};
use morphlink::control::qp::solve_clarabel;
use morphlink::control::{attitude_input_matrix, ControlConfig, Controller, Loop};
use morphlink::flight::{fly, FlightConfig};
use morphlink::planner::trajectory::{Segment, Trajectory};
use morphlink::vehicle::Vehicle;
use std::hint::black_box;

fn mpcs() -> (AugmentedMpc, AugmentedMpc) {
    let c = Controller::new(&Vehicle::paper(), ControlConfig::default()).unwrap();
    (c.mpc(Loop::Position).clone(), c.mpc(Loop::Attitude).clone())
}

/// A tracking state with a few centimetres / milliradians of error.
fn state(n: usize, scale: f64) -> Vec<f64> {
    (0..n)
        .map(|i| scale * (0.3 + 0.7 * ((i as f64) * 1.7).sin()))
        .collect()
}

fn position_bounds(v: &Vehicle) -> MoveBounds {
    let t = v.limits.tilt_max;
    let (tmin, tmax) = v.thrust_range();
    let w = v.weight();
    let (dt, dth) = (0.6 * t, 0.6 * w);
    MoveBounds::uniform(
        3,
        &[-t, -t, tmin - w],
        &[t, t, tmax - w],
        &[-dt, -dt, -dth],
        &[dt, dt, dth],
    )
}

fn bench(c: &mut Criterion) {
    let v = Vehicle::paper();
    let (mut pos, mut att) = mpcs();
    let pb = position_bounds(&v);
    let lim = v.effectiveness(0.14).torque_limits(v.weight());
    let ab = MoveBounds::uniform(
        3,
        &[-lim.x, -lim.y, -lim.z],
        &[lim.x, lim.y, lim.z],
        &[-0.6 * lim.x, -0.6 * lim.y, -0.6 * lim.z],
        &[0.6 * lim.x, 0.6 * lim.y, 0.6 * lim.z],
    );
    let xp = state(12, 0.02);
    let xa = state(12, 0.005);
    let mut g = c.benchmark_group("control");
    g.bench_function("position_mpc_step", |b| {
        b.iter(|| black_box(pos.solve(black_box(&xp), None, &[0.01, -0.02, 0.3], &pb)))
    });
    // Bounds tight enough that the QP has to activate constraints.
    let tight = MoveBounds::uniform(3, &[-0.02; 3], &[0.02; 3], &[-0.01; 3], &[0.01; 3]);
    let xbig = state(12, 0.5);
    g.bench_function("position_mpc_step_constrained", |b| {
        b.iter(|| black_box(pos.solve(black_box(&xbig), None, &[0.0; 3], &tight)))
    });
    let mut l = 0.11;
    g.bench_function("attitude_mpc_step_with_lpv_rebuild", |b| {
        b.iter(|| {
            l = if l > 0.179 { 0.11 } else { l + 0.001 };
            att.set_input_matrix(&attitude_input_matrix(&v, l)).unwrap();
            black_box(att.solve(black_box(&xa), None, &[0.0; 3], &ab))
        })
    });
    let mut du = [0.0; 3];
    g.bench_function("unconstrained_gain_step", |b| {
        b.iter(|| {
            pos.unconstrained_move(black_box(&xp), None, &mut du);
            black_box(du)
        })
    });
    // The identical constrained QP handed to Clarabel.
    pos.solve(&xbig, None, &[0.0; 3], &tight);
    let (f, rhs, _) = pos.last_problem();
    let (f, rhs) = (f.to_vec(), rhs.to_vec());
    let hm = pos.hessian().to_vec();
    let a = pos.constraint_matrix().to_vec();
    g.bench_function("clarabel_same_constrained_qp", |b| {
        b.iter(|| black_box(solve_clarabel(&hm, &f, &a, &rhs)))
    });
    g.finish();

    // 10 s of flight: a 6 m diagonal move with the arm shrinking, direct mode,
    // the seed's noise.
    let ramp = |a: f64, b: f64| -> Vec<f64> { (0..8).map(|i| if i < 4 { a } else { b }).collect() };
    let tr = Trajectory {
        segments: vec![Segment {
            t0: 0.0,
            duration: 9.5,
            control: [
                ramp(0.0, 4.0),
                ramp(0.0, 4.0),
                ramp(-1.0, -3.0),
                ramp(0.18, 0.11),
            ],
        }],
        yaw: 0.0,
    };
    let cfg = FlightConfig::default();
    let mut g = c.benchmark_group("flight");
    g.sample_size(10);
    g.bench_function("closed_loop_10s_direct", |b| {
        b.iter(|| black_box(fly(&v, &tr, &cfg).unwrap().summary.max_xy_error_m))
    });
    // The same through the FC's attitude controller (1 kHz, every plant step).
    let mut att = FlightConfig::default();
    att.control.mode = morphlink::control::OutputMode::Attitude;
    g.bench_function("closed_loop_10s_attitude", |b| {
        b.iter(|| black_box(fly(&v, &tr, &att).unwrap().summary.max_xy_error_m))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
