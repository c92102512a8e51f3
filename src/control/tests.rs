use super::attitude::attitude_model;
use super::mpc::{AugmentedMpc, MpcError};
use super::qp::QpStatus;
use super::*;
use crate::planner::trajectory::{Segment, Trajectory};
use morphlink_vehicle::{ArmServo, FlatState, Vehicle};
use nalgebra::{DMatrix, UnitQuaternion, Vector3};

/// A straight, rest-to-rest move of `d` (NED) over `dur` seconds from `p0`,
/// arm from `l0` to `l1` (degree-7 Bernstein: zero velocity, acceleration
/// and jerk at both ends).
fn move_traj(p0: Vector3<f64>, d: Vector3<f64>, l0: f64, l1: f64, dur: f64) -> Trajectory {
    let ramp = |a: f64, b: f64| -> Vec<f64> { (0..8).map(|i| if i < 4 { a } else { b }).collect() };
    Trajectory {
        segments: vec![Segment {
            t0: 0.0,
            duration: dur,
            control: [
                ramp(p0.x, p0.x + d.x),
                ramp(p0.y, p0.y + d.y),
                ramp(p0.z, p0.z + d.z),
                ramp(l0, l1),
            ],
        }],
        yaw: 0.0,
    }
}

fn hover_traj(l: f64) -> Trajectory {
    move_traj(Vector3::new(0.0, 0.0, -1.0), Vector3::zeros(), l, l, 5.0)
}

fn estimate_at(p: Vector3<f64>, arm: f64) -> Estimate {
    Estimate {
        t: 0.0,
        pos: p,
        vel: Vector3::zeros(),
        attitude: UnitQuaternion::identity(),
        body_rate: Vector3::zeros(),
        arm,
        arm_rate: 0.0,
    }
}

/// Euler's equation with the ZYX kinematics, the nonlinear attitude model
/// the LPV loop linearizes: state (roll, pitch, yaw, p, q, r).
fn attitude_dynamics(v: &Vehicle, l: f64, x: &[f64; 6], tau: &Vector3<f64>) -> [f64; 6] {
    let (ph, th) = (x[0], x[1]);
    let w = Vector3::new(x[3], x[4], x[5]);
    let i = v.inertia_diag(l);
    let wd = (tau - w.cross(&i.component_mul(&w))).component_div(&i);
    let (sp, cp) = ph.sin_cos();
    let (tt, ct) = (th.tan(), th.cos());
    [
        w.x + (sp * w.y + cp * w.z) * tt,
        cp * w.y - sp * w.z,
        (sp * w.y + cp * w.z) / ct,
        wd.x,
        wd.y,
        wd.z,
    ]
}

#[test]
fn lpv_rebuild_matches_a_direct_linearization_at_several_arm_lengths() {
    let v = Vehicle::paper();
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let dt = c.attitude_period();
    for l in [0.11, 0.13, 0.155, 0.18] {
        // Numerical Jacobians of the nonlinear model about hover at l.
        let h = 1e-6;
        let x0 = [0.0; 6];
        let mut a_num = DMatrix::zeros(6, 6);
        let mut b_num = DMatrix::zeros(6, 3);
        for j in 0..6 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (
                attitude_dynamics(&v, l, &xp, &Vector3::zeros()),
                attitude_dynamics(&v, l, &xm, &Vector3::zeros()),
            );
            for i in 0..6 {
                a_num[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        for j in 0..3 {
            let mut tp = Vector3::zeros();
            tp[j] = h;
            let (fp, fm) = (
                attitude_dynamics(&v, l, &x0, &tp),
                attitude_dynamics(&v, l, &x0, &(-tp)),
            );
            for i in 0..6 {
                b_num[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        // The controller's model at l, rebuilt from the nominal-arm build:
        // ë = s, ṡ = (δτ/I(l) − s)/τ_m. Its torque path must be the direct
        // linearization's ∂ω̇/∂τ through the motor lag, and its kinematics
        // the linearization's ∂γ̇/∂ω at hover.
        c.att_mpc
            .set_input_matrix(&attitude_input_matrix(&v, l))
            .unwrap();
        let tau_m = v.motor.time_constant;
        let (a_model, _) = attitude_model(tau_m);
        let b_model = attitude_input_matrix(&v, l);
        for i in 0..3 {
            for j in 0..3 {
                let lin = b_num[(3 + i, j)] / tau_m;
                let rel = (b_model[(6 + i, j)] - lin).abs() / lin.abs().max(1e-12);
                assert!(
                    if i == j {
                        rel < 1e-6
                    } else {
                        b_model[(6 + i, j)] == 0.0 && lin.abs() < 1e-6
                    },
                    "B at l = {l}, ({i},{j})"
                );
                assert!(
                    (a_model[(i, 3 + j)] - a_num[(i, 3 + j)]).abs() < 1e-6,
                    "kinematics ({i},{j})"
                );
            }
        }
        let m = c.mpc(Loop::Attitude);
        let (ad, gamma) = mpc::discretize(&a_model, dt);
        assert!((m.a_d() - &ad).amax() < 1e-12);
        let bd = gamma * &b_model;
        assert!((m.b_d() - &bd).amax() <= 1e-12 * bd.amax());
        // And H equals a from-scratch build at that l.
        let fresh = AugmentedMpc::new(
            a_model,
            &b_model,
            attitude_model(tau_m).1,
            dt,
            m.ny,
            3,
            &c.cfg.attitude_weights.output,
            &c.cfg.attitude_weights.moves,
        )
        .and_then(|f| f.with_output_horizons(m.output_horizons()))
        .unwrap();
        assert!((m.h() - fresh.h()).amax() <= 1e-12 * fresh.h().amax());
        let hm: f64 = m
            .hessian()
            .iter()
            .zip(fresh.hessian())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let scale = fresh.hessian().iter().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(hm <= 1e-9 * scale);
    }
}

#[test]
fn hover_on_the_reference_gives_the_feedforward_and_no_correction() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.18);
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let est = estimate_at(Vector3::new(0.0, 0.0, -1.0), 0.18);
    for k in 0..10 {
        let out = c.step(&est, &tr, k as f64 * c.attitude_period());
        assert!((out.thrust - v.weight()).abs() < 1e-9);
        assert!(out.torque.norm() < 1e-12);
        for w in out.motor_speed {
            assert!((w - v.hover_speed()).abs() < 1e-6);
        }
        assert!(out.attitude_target.angle() < 1e-12);
        let d = out.diagnostics;
        assert_eq!(d.position_updated, k % 5 == 0);
        assert!(d.feedforward_ok && !d.position.fallback);
        assert_eq!(d.position.status, QpStatus::Solved);
        assert!((out.servo_angle - ArmServo::new(&v).static_angle(0.18)).abs() < 1e-12);
    }
    assert_eq!(c.fallback_count(), (0, 0));
}

#[test]
fn position_errors_command_the_right_tilt_and_thrust() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.18);
    // Vehicle 0.2 m south of, 0.2 m west of and 0.2 m below the reference.
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let est = estimate_at(Vector3::new(-0.2, -0.2, -0.8), 0.18);
    let out = c.step(&est, &tr, 0.0);
    let [roll, pitch, _] = out.diagnostics.target_rpy;
    assert!(pitch < 0.0, "must pitch nose down to go north, got {pitch}");
    assert!(roll > 0.0, "must roll right to go east, got {roll}");
    assert!(out.thrust > v.weight(), "must climb");
    // A 10 m error saturates the tilt at its bound (what the thrust bound
    // carries the weight at: `tilt_limit`) and the moves at theirs.
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let est = estimate_at(Vector3::new(-10.0, 0.0, -1.0), 0.18);
    // The tilt moves at most tilt_rate_max per second (3 rad/s: 0.06 rad per
    // 20 ms step), so the bound is reached after 11 position steps.
    let step_max = 3.0 * c.position_period();
    let (mut last, mut bound) = (0.0, 0.0);
    for k in 0..100 {
        let out = c.step(&est, &tr, k as f64 * c.attitude_period());
        let d = out.diagnostics.position;
        let (vu, vd) = d.violation();
        assert!(vu <= 1e-12 && vd <= 1e-12, "violation {vu} {vd}");
        assert!(!d.fallback);
        assert!(d.du[1].abs() <= step_max + 1e-12, "tilt move {}", d.du[1]);
        assert!((d.du_max[1] - step_max).abs() < 1e-12);
        last = d.u[1];
        bound = d.u_min[1];
    }
    assert!(bound >= -v.limits.tilt_max && bound <= -0.2 * v.limits.tilt_max);
    assert!((last - bound).abs() < 1e-9, "pitch {last} at bound {bound}");
}

#[test]
fn torque_bounds_move_with_the_arm_length() {
    let v = Vehicle::paper();
    let mut bounds = Vec::new();
    for l in [0.18, 0.11] {
        let tr = hover_traj(l);
        let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
        let out = c.step(&estimate_at(Vector3::new(0.0, 0.0, -1.0), l), &tr, 0.0);
        bounds.push(out.diagnostics.attitude.unwrap().u_max);
    }
    assert!((bounds[1][0] / bounds[0][0] - 0.11 / 0.18).abs() < 1e-12);
    assert!((bounds[1][1] / bounds[0][1] - 0.11 / 0.18).abs() < 1e-12);
    assert!(
        (bounds[1][2] - bounds[0][2]).abs() < 1e-15,
        "yaw bound does not depend on l"
    );
}

#[test]
fn attitude_errors_command_restoring_torques_within_bounds() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.14);
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let mut est = estimate_at(Vector3::new(0.0, 0.0, -1.0), 0.14);
    // Rolled 0.3 rad right and yawed 0.2 rad: torques must push back.
    est.attitude = UnitQuaternion::from_euler_angles(0.3, 0.0, 0.2);
    for k in 0..20 {
        let out = c.step(&est, &tr, k as f64 * c.attitude_period());
        let d = out.diagnostics.attitude.unwrap();
        let (vu, vd) = d.violation();
        assert!(vu <= 1e-12 && vd <= 1e-12);
        if k > 0 {
            assert!(out.torque.x < 0.0 && out.torque.z < 0.0, "{}", out.torque);
        }
    }
}

#[test]
fn qp_export_is_the_problem_solved() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.18);
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    assert!(c.export_qp(Loop::Position).is_none());
    let est = estimate_at(Vector3::new(-3.0, 1.0, -1.0), 0.18);
    c.step(&est, &tr, 0.0);
    let q = c.export_qp(Loop::Position).unwrap();
    assert_eq!((q.n, q.m, q.cones.zero, q.cones.nonneg), (9, 36, 0, 36));
    assert!(q.max_violation(&q.x) < 1e-9);
    // The solution minimizes the exported objective among nearby feasible
    // points (it is the optimum of a convex problem).
    let f0 = q.objective(&q.x);
    for k in 0..9 {
        for s in [-1e-4, 1e-4] {
            let mut x = q.x.clone();
            x[k] += s;
            if q.max_violation(&x) <= 0.0 {
                assert!(q.objective(&x) >= f0 - 1e-12);
            }
        }
    }
    let text = serde_json::to_string(&q).unwrap();
    assert!(text.contains("\"P\"") && text.contains("\"cones\""));
}

#[test]
fn bad_estimates_and_configs_never_panic() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.18);
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let mut est = estimate_at(Vector3::new(0.0, 0.0, -1.0), 0.18);
    est.pos.x = f64::NAN;
    let out = c.step(&est, &tr, 0.0);
    assert!(out.diagnostics.bad_estimate);
    assert!(out.motor_speed.iter().all(|w| w.is_finite()));
    assert_eq!(c.fallback_count().0, 1);

    let bad = |f: &dyn Fn(&mut ControlConfig)| {
        let mut cfg = ControlConfig::default();
        f(&mut cfg);
        Controller::new(&v, cfg)
            .expect_err("config should be refused")
            .to_string()
    };
    assert!(bad(&|c| c.position_rate_hz = 0.0).contains("position_rate_hz"));
    assert!(bad(&|c| c.position_rate_hz = 70.0).contains("integer multiple"));
    assert!(bad(&|c| c.median_filter = Some(4)).contains("odd"));
    assert!(bad(&|c| c.nu = 30).contains("nu"));
    assert!(bad(&|c| c.attitude_weights.moves = [0.0; 3]).contains("move weights"));
    assert!(bad(&|c| c.feedforward_lead_s = Some([-0.1, 0.0])).contains("feedforward_lead_s"));
    assert!(bad(&|c| c.tilt_rate_max = Some(0.0)).contains("tilt_rate_max"));
    assert!(bad(&|c| c.position_ny = Some(2)).contains("nu"));
    assert!(bad(&|c| c.position_jump_m = Some(-1.0)).contains("position_jump_m"));
}

/// In `Attitude` mode the FC gets the plan's attitude `feedforward_lead_s`
/// ahead (it flies it that late); in `Direct` mode the plan's attitude now.
#[test]
fn attitude_mode_leads_the_plans_attitude_by_the_fc_lag() {
    let v = Vehicle::paper();
    let a = Vector3::new(0.0, 0.0, -1.0);
    let tr = move_traj(a, Vector3::new(3.0, 2.0, -1.0), 0.18, 0.18, 3.0);
    let plan_rpy = |t: f64| {
        let s = FlatState::from_flat(&v, &tr.flat_output(t)).unwrap();
        [s.roll, s.pitch]
    };
    let t = 0.5;
    // The lead must be visible at this tolerance.
    assert!((plan_rpy(t + 0.17)[0] - plan_rpy(t)[0]).abs() > 0.01);
    let est = Estimate {
        pos: tr.position(t),
        vel: tr.flat_output(t).pos[1],
        ..estimate_at(a, 0.18)
    };
    for (mode, lead) in [(OutputMode::Direct, 0.0), (OutputMode::Attitude, 0.17)] {
        let cfg = ControlConfig {
            mode,
            // The lag state from the (level) estimate would add a correction.
            measured_lag_state: Some(false),
            ..ControlConfig::default()
        };
        let mut c = Controller::new(&v, cfg).unwrap();
        let out = c.step(&Estimate { t, ..est }, &tr, t);
        let want = plan_rpy(t + lead);
        let got = out.diagnostics.target_rpy;
        assert!(want[0].abs() > 0.02, "the plan must tilt: {want:?}");
        for i in 0..2 {
            assert!(
                (got[i] - want[i]).abs() < 2e-3,
                "{mode:?}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn servo_follows_the_plans_arm_through_the_inverse_model() {
    let v = Vehicle::paper();
    let tr = move_traj(
        Vector3::new(0.0, 0.0, -1.0),
        Vector3::zeros(),
        0.18,
        0.11,
        3.0,
    );
    let mut c = Controller::new(&v, ControlConfig::default()).unwrap();
    let s = ArmServo::new(&v);
    let est = estimate_at(Vector3::new(0.0, 0.0, -1.0), 0.18);
    for k in 0..750 {
        let t = k as f64 * c.attitude_period();
        let out = c.step(&est, &tr, t);
        let f = tr.flat_output(t);
        let want = s.command(f.arm[0], f.arm[1], f.arm[2]).angle;
        // The slow 3 s plan never needs the servo's slew limit.
        assert!((out.servo_angle - want).abs() < 1e-9, "t = {t}");
    }
}

#[test]
fn median_filter_option_keeps_inputs_inside_bounds() {
    let v = Vehicle::paper();
    let tr = hover_traj(0.18);
    let cfg = ControlConfig {
        median_filter: Some(5),
        ..ControlConfig::default()
    };
    let mut c = Controller::new(&v, cfg).unwrap();
    let est = estimate_at(Vector3::new(-2.0, 1.0, -1.5), 0.18);
    for k in 0..100 {
        let out = c.step(&est, &tr, k as f64 * c.attitude_period());
        let (a, b) = out.diagnostics.position.violation();
        let (c2, d) = out.diagnostics.attitude.unwrap().violation();
        assert!(a.max(b).max(c2).max(d) <= 1e-12);
    }
}

#[test]
fn the_attitude_horizon_is_its_own_and_checked() {
    let v = Vehicle::paper();
    let cfg = ControlConfig {
        attitude_ny: Some(2),
        ..ControlConfig::default()
    };
    assert!(matches!(
        Controller::new(&v, cfg),
        Err(ControlError::Mpc(MpcError::Horizon { ny: 2, nu: 3 }))
    ));
    // Yaw on the roll/pitch horizon here, so that P's rows are that horizon.
    let same_yaw = ControlConfig {
        yaw_ny: None,
        ..ControlConfig::default()
    };
    let short = Controller::new(&v, same_yaw.clone()).unwrap();
    let long = Controller::new(
        &v,
        ControlConfig {
            attitude_ny: Some(40),
            ..same_yaw
        },
    )
    .unwrap();
    let rows = |c: &Controller, l: Loop| c.mpc(l).p().nrows();
    assert_eq!(
        rows(&long, Loop::Attitude),
        2 * rows(&short, Loop::Attitude)
    );
    assert_eq!(rows(&long, Loop::Position), rows(&short, Loop::Position));
}

/// Yaw 40 steps ahead and roll/pitch 20: the MPC predicts 40 and weights
/// roll/pitch over their first 20 only, which leaves their gain exactly
/// that of a 20-step MPC (the axes are decoupled).
#[test]
fn yaw_has_its_own_horizon_and_roll_pitch_keep_theirs() {
    let v = Vehicle::paper();
    let def = Controller::new(
        &v,
        ControlConfig {
            yaw_ny: Some(40),
            ..ControlConfig::default()
        },
    )
    .unwrap();
    assert_eq!(def.mpc(Loop::Attitude).output_horizons(), &[20, 20, 40]);
    assert_eq!(def.mpc(Loop::Attitude).p().nrows(), 3 * 40);
    let short = Controller::new(
        &v,
        ControlConfig {
            yaw_ny: None,
            ..ControlConfig::default()
        },
    )
    .unwrap();
    let gain = |c: &Controller| {
        let mut m = c.mpc(Loop::Attitude).clone();
        let x: Vec<f64> = (0..12).map(|i| 0.01 * (i as f64 - 5.0)).collect();
        let mut du = [0.0; 3];
        m.unconstrained_move(&x, None, &mut du);
        du
    };
    let (a, b) = (gain(&def), gain(&short));
    for k in 0..2 {
        assert!(
            (a[k] - b[k]).abs() <= 1e-9 * b[k].abs().max(1e-9),
            "{a:?} {b:?}"
        );
    }
    assert!(
        (a[2] - b[2]).abs() > 1e-3 * b[2].abs(),
        "yaw's gain changes"
    );
    assert!(matches!(
        Controller::new(
            &v,
            ControlConfig {
                yaw_ny: Some(1),
                ..ControlConfig::default()
            }
        ),
        Err(ControlError::Mpc(MpcError::Horizon { ny: 1, nu: 3 }))
    ));
}

/// The lightest damping ratio of the attitude loop's unconstrained closed
/// loop on axis `k` (its own model, discrete), at arm length `l`.
fn attitude_axis_damping(cfg: ControlConfig, k: usize, l: f64) -> (f64, f64) {
    let v = Vehicle::paper();
    let mut c = Controller::new(&v, cfg).unwrap();
    c.att_mpc
        .set_input_matrix(&attitude_input_matrix(&v, l))
        .unwrap();
    let dt = c.attitude_period();
    // Axis k's states in x = (e, ė, s) and in x_a = (Δx, e).
    let idx = [k, 3 + k, 6 + k];
    let mut gain = [0.0; 4];
    for (j, g) in gain.iter_mut().enumerate() {
        let mut xa = [0.0; 12];
        xa[if j < 3 { idx[j] } else { 9 + k }] = 1.0;
        let mut du = [0.0; 3];
        c.att_mpc.unconstrained_move(&xa, None, &mut du);
        *g = du[k];
    }
    let (ad, bd) = (c.att_mpc.a_d(), c.att_mpc.b_d());
    // z = (x(k), x(k−1), u(k−1)); u(k) = u(k−1) + K_Δx (x − x_prev) + K_y e.
    let mut u_row = [0.0; 7];
    for j in 0..3 {
        u_row[j] += gain[j];
        u_row[3 + j] -= gain[j];
    }
    u_row[0] += gain[3];
    u_row[6] = 1.0;
    let mut cl = DMatrix::zeros(7, 7);
    for i in 0..3 {
        for j in 0..3 {
            cl[(i, j)] = ad[(idx[i], idx[j])];
        }
        for (j, u) in u_row.iter().enumerate() {
            cl[(i, j)] += bd[(idx[i], k)] * u;
        }
        cl[(3 + i, i)] = 1.0;
    }
    for (j, u) in u_row.iter().enumerate() {
        cl[(6, j)] = *u;
    }
    least_damped(&cl, dt)
}

/// The least damped pole of the discrete closed loop `cl` (sampled at
/// `dt`) with a frequency of its own (s = ln z / dt): (ζ, Hz).
fn least_damped(cl: &DMatrix<f64>, dt: f64) -> (f64, f64) {
    cl.complex_eigenvalues()
        .iter()
        .map(|z| z.ln() / dt)
        .filter(|s| s.im > 1e-6)
        .map(|s| (-s.re / s.norm(), s.norm() / (2.0 * std::f64::consts::PI)))
        .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a })
}

/// Issue 10 item 6, the yaw tone's cause: on the 80 ms roll/pitch horizon
/// the yaw axis (a tenth of the roll torque on twice the inertia) gets an
/// MPC gain with almost no rate damping, and its linear closed loop has a
/// 4.1 Hz pole at ζ ≈ 0 at full arm (5.3 Hz, ζ ≈ 0.23 short) that the
/// sensor noise rings. Yaw's own 40-step horizon damps it (ζ > 0.6), and
/// roll keeps its well-damped loop either way.
#[test]
fn the_yaw_horizon_damps_the_yaw_mode_that_rang() {
    let short = || ControlConfig {
        yaw_ny: None,
        ..ControlConfig::default()
    };
    let long = || ControlConfig {
        yaw_ny: Some(40),
        ..ControlConfig::default()
    };
    let (z, f) = attitude_axis_damping(short(), 2, 0.18);
    assert!(z < 0.05 && (3.5..5.0).contains(&f), "ζ {z}, {f} Hz");
    let (z, f) = attitude_axis_damping(short(), 2, 0.11);
    assert!(z < 0.3 && (4.5..6.0).contains(&f), "ζ {z}, {f} Hz");
    for l in [0.11, 0.145, 0.18] {
        let (z, f) = attitude_axis_damping(long(), 2, l);
        assert!(z > 0.6 && f < 3.0, "l {l}: ζ {z}, {f} Hz");
        let (z, _) = attitude_axis_damping(long(), 0, l);
        assert!(z > 0.5, "roll at l {l}: ζ {z}");
    }
}

/// The least damped pole of the position loop's unconstrained law on the
/// right axis (roll), closed around a PX4-like FC attitude loop as the SITL
/// flies it (`morphlink_sim::AttitudeController`: attitude P `ka`, rate P
/// `kr`, rate I `ki`, the motors' first-order lag `tm`; no saturation), with
/// the position loop's measured tilt (and tilt rate) fed back: (ζ, Hz).
fn position_loop_around_the_fc(
    cfg: ControlConfig,
    ka: f64,
    kr: f64,
    ki: f64,
    tm: f64,
) -> (f64, f64) {
    let v = Vehicle::paper();
    let mut c = Controller::new(&v, cfg).unwrap();
    let dt = c.position_period();
    let nx = c.pos_mpc.a_d().nrows();
    // Right axis: e 1, ė 4, s_φ 6, ṡ_φ 9 (with the FC loop), y 1; input δφ.
    let mut idx = vec![1usize, 4, 6];
    if nx == 11 {
        idx.push(9);
    }
    let nm = idx.len();
    let mut gain = vec![0.0; nm + 1];
    for (j, g) in gain.iter_mut().enumerate() {
        let mut xa = vec![0.0; nx + 3];
        xa[if j < nm { idx[j] } else { nx + 1 }] = 1.0;
        let mut du = [0.0; 3];
        c.pos_mpc.unconstrained_move(&xa, None, &mut du);
        *g = du[0];
    }
    // The plant: (e, ė, φ, p, angular acceleration, rate integrator).
    let mut a = DMatrix::zeros(6, 6);
    let mut b = DMatrix::zeros(6, 1);
    a[(0, 1)] = 1.0;
    a[(1, 2)] = v.body.gravity;
    a[(2, 3)] = 1.0;
    a[(3, 4)] = 1.0;
    a[(4, 2)] = -kr * ka / tm;
    a[(4, 3)] = -kr / tm;
    a[(4, 4)] = -1.0 / tm;
    a[(4, 5)] = 1.0 / tm;
    b[(4, 0)] = kr * ka / tm;
    a[(5, 2)] = -ki * ka;
    a[(5, 3)] = -ki;
    b[(5, 0)] = ki * ka;
    // ZOH over the position period, composed from 40 short steps (the
    // Taylor discretization wants ‖A·dt‖ ≲ 1).
    let n = 40;
    let (p1, g1) = super::mpc::discretize(&a, dt / n as f64);
    let g1 = &g1 * &b;
    let mut phi = DMatrix::identity(6, 6);
    let mut gam = DMatrix::zeros(6, 1);
    for _ in 0..n {
        gam = &p1 * &gam + &g1;
        phi = &p1 * &phi;
    }
    // z = (plant, the measured model states one step back, u(k−1));
    // u(k) = u(k−1) + K_Δx·(x(k) − x(k−1)) + K_y·e(k), x the plant's first nm.
    let nz = 6 + nm + 1;
    let mut u_row = vec![0.0; nz];
    for j in 0..nm {
        u_row[j] += gain[j];
        u_row[6 + j] -= gain[j];
    }
    u_row[0] += gain[nm];
    u_row[nz - 1] = 1.0;
    let mut cl = DMatrix::zeros(nz, nz);
    for i in 0..6 {
        for j in 0..6 {
            cl[(i, j)] = phi[(i, j)];
        }
        for (j, u) in u_row.iter().enumerate() {
            cl[(i, j)] += gam[(i, 0)] * u;
        }
    }
    for j in 0..nm {
        cl[(6 + j, j)] = 1.0;
    }
    for (j, u) in u_row.iter().enumerate() {
        cl[(nz - 1, j)] = *u;
    }
    least_damped(&cl, dt)
}

/// Issue 10: in Attitude mode the position loop feeds the measured tilt
/// back, a loop through the FC. With the FC modelled as a first-order lag
/// (0.17 s) that loop had ζ ≈ 0.03 at 3 Hz on the nominal motors and was
/// unstable with motors twice as slow (the ±0.2 rad ring of `motor_lag_x2`);
/// with the FC's attitude-P / rate-P cascade in the model (`fc_loop`) it is
/// damped, and stays stable up to three times the motor lag.
#[test]
fn the_fc_cascade_in_the_position_model_tolerates_slower_motors() {
    let (ka, kr, ki) = (6.0, 18.0, 2.0);
    let tm = Vehicle::paper().motor.time_constant;
    let attitude = |fc_loop| ControlConfig {
        mode: OutputMode::Attitude,
        fc_loop,
        ..ControlConfig::default()
    };
    let lag = |k: f64| position_loop_around_the_fc(attitude(None), ka, kr, ki, k * tm);
    let fc = |k: f64| position_loop_around_the_fc(attitude(Some([ka, kr])), ka, kr, ki, k * tm);
    for k in [1.0, 2.0, 3.0] {
        eprintln!(
            "motor lag ×{k}: first-order model {:?}, FC cascade {:?}",
            lag(k),
            fc(k)
        );
    }
    let (z, f) = lag(1.0);
    assert!(
        z < 0.1 && (2.5..3.5).contains(&f),
        "first-order, nominal: ζ {z} at {f} Hz"
    );
    assert!(lag(2.0).0 < 0.0, "first-order, ×2: {:?}", lag(2.0));
    assert!(fc(1.0).0 > 0.4, "cascade, nominal: {:?}", fc(1.0));
    assert!(fc(2.0).0 > 0.15, "cascade, ×2: {:?}", fc(2.0));
    assert!(fc(3.0).0 > 0.0, "cascade, ×3: {:?}", fc(3.0));
}
