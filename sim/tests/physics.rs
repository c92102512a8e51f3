//! The plant against closed-form physics and an independent integration.

use morphlink_sim::{
    ActuatorCommand, AttitudeController, AttitudeGains, DisturbanceConfig, MotorFailure, Plant,
    PlantConfig, PlantState,
};
use morphlink_vehicle::{ArmServo, Vehicle};
use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector4};

fn free_space() -> PlantConfig {
    PlantConfig {
        ground: false,
        ..Default::default()
    }
}

fn hover_plant(arm: f64) -> Plant {
    let v = Vehicle::paper();
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), arm);
    Plant::with_state(v, PlantConfig::default(), s)
}

/// Motor speeds giving hover thrust plus roll torque `tau_x` at arm `l`.
fn roll_speeds(v: &Vehicle, l: f64, tau_x: f64) -> [f64; 4] {
    let w2 = v
        .effectiveness(l)
        .inverse(&Vector4::new(v.weight(), tau_x, 0.0, 0.0));
    [w2[0].sqrt(), w2[1].sqrt(), w2[2].sqrt(), w2[3].sqrt()]
}

#[test]
fn hover_at_trim_stays_put_for_ten_seconds() {
    for arm in [0.18, 0.11, 0.145] {
        let mut p = hover_plant(arm);
        let v = p.vehicle().clone();
        p.advance(&ActuatorCommand::hover(&v, arm), 10.0);
        let s = p.state();
        assert!((p.time() - 10.0).abs() < 1e-9);
        let drift = (s.pos - Vector3::new(0.0, 0.0, -1.0)).norm();
        assert!(drift < 1e-6, "arm {arm}: drift {drift}");
        assert!(s.vel.norm() < 1e-7 && s.body_rate.norm() < 1e-9);
        assert!((s.arm - arm).abs() < 1e-9 && !s.on_ground);
    }
}

#[test]
fn free_fall_matches_g() {
    let v = Vehicle::paper();
    let mut s = Plant::hover_state(&v, Vector3::new(3.0, -2.0, -100.0), 0.18);
    s.motor_speed = [0.0; 4];
    s.vel = Vector3::new(1.0, 0.5, 0.0);
    let mut p = Plant::with_state(v.clone(), free_space(), s);
    let stop = ActuatorCommand::stopped(&v, 0.18);
    p.advance(&stop, 2.0);
    let t = 2.0;
    let g = v.body.gravity;
    let s = p.state();
    assert!((s.pos.z - (-100.0 + 0.5 * g * t * t)).abs() < 1e-9);
    assert!((s.vel.z - g * t).abs() < 1e-9);
    assert!((s.pos.x - 5.0).abs() < 1e-9 && (s.pos.y + 1.0).abs() < 1e-9);
}

#[test]
fn pure_roll_torque_gives_tau_over_ixx_at_the_current_arm() {
    let v = Vehicle::paper();
    let tau = 0.02;
    for l in [0.11, 0.145, 0.18] {
        let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -10.0), l);
        s.motor_speed = roll_speeds(&v, l, tau);
        let cmd = ActuatorCommand {
            motor_speed: s.motor_speed,
            servo_angle: s.servo_angle,
        };
        let mut p = Plant::with_state(v.clone(), free_space(), s);
        p.advance(&cmd, 0.1);
        // ω = (p, 0, 0) keeps ω × Iω = 0, so p grows linearly.
        let expected = tau / v.inertia_diag(l).x * 0.1;
        let got = p.state().body_rate.x;
        assert!(
            (got - expected).abs() < 1e-9 * expected,
            "l {l}: {got} vs {expected}"
        );
        assert!(p.state().body_rate.y.abs() < 1e-12 && p.state().body_rate.z.abs() < 1e-12);
    }
}

#[test]
fn shorter_arm_at_the_same_motor_speeds_gives_less_roll_torque_as_b_says() {
    let v = Vehicle::paper();
    // The same motor speeds on both arms: the differential of a long-arm
    // roll torque.
    let speeds = roll_speeds(&v, 0.18, 0.02);
    let mut torque = Vec::new();
    for l in [0.18, 0.11] {
        let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -10.0), l);
        s.motor_speed = speeds;
        let cmd = ActuatorCommand {
            motor_speed: speeds,
            servo_angle: s.servo_angle,
        };
        let mut p = Plant::with_state(v.clone(), free_space(), s);
        p.step(&cmd);
        let accel = p.state().body_rate.x / 1e-3;
        torque.push(accel * v.inertia_diag(l).x);
        let w2 = Vector4::from(speeds).map(|w| w * w);
        let b_says = v.effectiveness(l).wrench(&w2)[1];
        assert!((accel * v.inertia_diag(l).x - b_says).abs() < 1e-9 * b_says);
    }
    assert!((torque[0] / torque[1] - 0.18 / 0.11).abs() < 1e-9);
}

fn angular_momentum_world(v: &Vehicle, s: &PlantState) -> Vector3<f64> {
    s.attitude * v.inertia_diag(s.arm).component_mul(&s.body_rate)
}

#[test]
fn motors_off_conserve_energy_and_angular_momentum() {
    let v = Vehicle::paper();
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -50.0), 0.16);
    s.motor_speed = [0.0; 4];
    s.body_rate = Vector3::new(1.0, -2.0, 0.5);
    s.vel = Vector3::new(1.0, 2.0, -3.0);
    s.attitude = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
    let energy = |s: &PlantState| {
        let i = v.inertia_diag(s.arm);
        0.5 * s.body_rate.dot(&i.component_mul(&s.body_rate))
            + 0.5 * v.body.mass * s.vel.norm_squared()
            - v.weight() * s.pos.z
    };
    let l0 = angular_momentum_world(&v, &s);
    let e0 = energy(&s);
    let stop = ActuatorCommand::stopped(&v, 0.16);
    let mut p = Plant::with_state(v.clone(), free_space(), s);
    p.advance(&stop, 3.0);
    let s = p.state();
    assert!((angular_momentum_world(&v, s) - l0).norm() < 1e-9 * l0.norm());
    assert!((energy(s) - e0).abs() < 1e-9 * e0.abs());
    assert!(s.body_rate.norm() > 0.5, "it really tumbled");
}

#[test]
fn moving_arms_keep_angular_momentum_through_the_i_dot_term() {
    // Pods move radially, so they carry no extra angular momentum: L = I(l)·ω
    // stays constant while I(l) shrinks. That only holds with the İ(l)·ω term.
    let v = Vehicle::paper();
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -50.0), 0.18);
    s.motor_speed = [0.0; 4];
    s.body_rate = Vector3::new(0.5, 0.2, 1.5);
    let l0 = angular_momentum_world(&v, &s);
    let cmd = ActuatorCommand::stopped(&v, 0.115);
    let mut p = Plant::with_state(v.clone(), free_space(), s);
    p.advance(&cmd, 0.6);
    let s = *p.state();
    assert!(s.arm < 0.12, "the arm moved in: {}", s.arm);
    let l1 = angular_momentum_world(&v, &s);
    assert!((l1 - l0).norm() < 1e-7 * l0.norm(), "{l0} → {l1}");
    // The body spins up as the arms come in (the skater's pirouette).
    assert!(s.body_rate.norm() > 1.2 * 1.6);
}

#[test]
fn arm_step_response_matches_the_servo_transfer_function() {
    let mut v = Vehicle::paper();
    // Without the slew limit the angle steps at t = 0, as in the closed form.
    v.servo.angle_rate_max = 1e9;
    let srv = ArmServo::new(&v);
    let mut p = Plant::new(v.clone(), PlantConfig::default());
    let cmd = ActuatorCommand::stopped(&v, 0.12);
    let mut worst: f64 = 0.0;
    for _ in 0..600 {
        p.step(&cmd);
        let want = srv.step_response(0.18, 0.12, p.time());
        worst = worst.max((p.state().arm - want).abs());
    }
    assert!(worst < 1e-6, "worst error {worst}");
    // And through the settling time it has settled to 2 %.
    assert!((p.state().arm - 0.12).abs() < 0.02 * 0.06);
}

#[test]
fn servo_slew_and_hard_stops_limit_the_arm() {
    let v = Vehicle::paper();
    let srv = ArmServo::new(&v);
    let mut p = Plant::new(v.clone(), PlantConfig::default());
    let cmd = ActuatorCommand::stopped(&v, 0.11);
    p.advance(&cmd, 0.02);
    // 20 ms at 8 rad/s: the servo has turned 0.16 rad, no more.
    let turned = srv.static_angle(0.18) - p.state().servo_angle;
    assert!((turned - 0.16).abs() < 1e-9, "{turned}");
    p.advance(&cmd, 1.0);
    assert!((p.state().arm - 0.11).abs() < 1e-4);
    // Ask beyond the stops: the angle range allows 0.2 m, the stop holds 0.18.
    let out = ActuatorCommand {
        motor_speed: [0.0; 4],
        servo_angle: v.servo.angle_max,
    };
    let mut max_arm: f64 = 0.0;
    for _ in 0..1000 {
        p.step(&out);
        max_arm = max_arm.max(p.state().arm);
    }
    assert!(max_arm <= v.arm.max && (p.state().arm - v.arm.max).abs() < 1e-12);
    assert_eq!(p.state().servo_angle, v.servo.angle_max);
}

#[test]
fn ground_holds_a_vehicle_that_cannot_lift_and_catches_a_falling_one() {
    let v = Vehicle::paper();
    let (w_min, w_max) = v.speed_range();
    let mut p = Plant::new(v.clone(), PlantConfig::default());
    assert!(p.state().on_ground);
    let idle = ActuatorCommand {
        motor_speed: [w_min; 4],
        servo_angle: p.state().servo_angle,
    };
    p.advance(&idle, 2.0);
    assert!(p.state().on_ground && p.state().pos.z == 0.0 && p.state().vel.norm() == 0.0);
    let full = ActuatorCommand {
        motor_speed: [w_max; 4],
        ..idle
    };
    p.advance(&full, 0.5);
    assert!(!p.state().on_ground && p.state().pos.z < -0.1);
    // Motors off: it falls back and lands, never below z = 0.
    let stop = ActuatorCommand::stopped(&v, 0.18);
    for _ in 0..3000 {
        p.step(&stop);
        assert!(p.state().pos.z <= 0.0);
    }
    assert!(p.state().on_ground && p.state().vel.norm() == 0.0);
}

/// A soft touch-down is a landing: level, and the vehicle lifts off again.
/// A hard or tilted one is a crash: it stays where and as it hit, with the
/// impact recorded, whatever the motors do afterwards.
#[test]
fn a_crash_stays_crashed_and_a_soft_landing_can_take_off_again() {
    let v = Vehicle::paper();
    let (_, w_max) = v.speed_range();
    let full = ActuatorCommand {
        motor_speed: [w_max; 4],
        ..ActuatorCommand::hover(&v, 0.18)
    };
    // Soft: 0.3 m/s down at 1 cm, motors a little below hover.
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -0.01), 0.18);
    s.vel.z = 0.3;
    s.on_ground = false;
    let mut p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    let mut sink = ActuatorCommand::hover(&v, 0.18);
    sink.motor_speed = [0.95 * v.hover_speed(); 4];
    p.advance(&sink, 0.2);
    let td = p.last_touchdown().expect("touched down");
    assert!(
        !td.crashed && td.speed < 0.5 && p.crash().is_none(),
        "{td:?}"
    );
    assert!(p.state().on_ground && p.state().tilt() < 1e-12);
    p.advance(&full, 0.3);
    assert!(!p.state().on_ground && p.state().pos.z < -0.05);

    // Hard: dropped from 2 m rolled 0.3 rad, motors stopped.
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -2.0), 0.18);
    s.attitude = nalgebra::UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
    s.motor_speed = [0.0; 4];
    let mut p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    p.advance(&ActuatorCommand::stopped(&v, 0.18), 1.0);
    let crash = p.crash().expect("a 2 m drop is a crash");
    let want = (2.0 * v.body.gravity * 2.0f64).sqrt();
    assert!(
        crash.crashed && (crash.speed - want).abs() < 0.05,
        "{crash:?}"
    );
    assert!((crash.roll - 0.3).abs() < 1e-6 && (crash.tilt - 0.3).abs() < 1e-6);
    assert_eq!(p.touchdowns(), 1);
    // Full throttle: it stays down, tilted as it hit; a burst does not move it.
    p.advance(&full, 1.0);
    p.apply_position_disturbance(Vector3::new(0.0, 0.0, -1.0));
    p.advance(&full, 0.5);
    assert!(p.state().on_ground && p.state().pos.z == 0.0);
    assert!((p.state().tilt() - 0.3).abs() < 1e-6);
    // Tilted beyond 45° even slowly: a crash too.
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -0.01), 0.18);
    s.attitude = nalgebra::UnitQuaternion::from_euler_angles(0.0, 1.0, 0.0);
    s.vel.z = 0.2;
    s.on_ground = false;
    let mut p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    p.advance(&ActuatorCommand::stopped(&v, 0.18), 0.2);
    assert!(p.crash().is_some_and(|c| c.speed < 1.0 && c.tilt > 0.9));
}

#[test]
fn same_seed_same_run_and_noise_is_the_seeds_uniform_form() {
    let run_with = |seed: u64, centered: bool| {
        let v = Vehicle::paper();
        let mut cfg = PlantConfig {
            seed,
            ..Default::default()
        };
        cfg.measurement_noise.amplitude = 0.01;
        cfg.measurement_noise.centered = centered;
        cfg.motor_noise.enabled = true;
        let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.18);
        let mut p = Plant::with_state(v.clone(), cfg, s);
        let mut worst: f64 = 0.0;
        let mut lowest = f64::INFINITY;
        for _ in 0..500 {
            p.step(&ActuatorCommand::hover(&v, 0.18));
            let d = p.measured().pos - p.state().pos;
            worst = worst.max(d.max());
            lowest = lowest.min(d.min());
        }
        (*p.state(), p.measured(), worst, lowest)
    };
    let run = |seed| run_with(seed, false);
    let a = run(1);
    let b = run(1);
    let c = run(2);
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_ne!(a.0, c.0);
    // One-sided 0.01·rand: in [0, 0.01), spread over most of it.
    assert!(a.2 < 0.01 && a.2 > 0.009 && a.3 >= 0.0 && a.3 < 0.001);
    // The default, zero-mean 0.01·(rand − ½): in [−0.005, 0.005).
    let cfg = PlantConfig::default();
    assert!(cfg.measurement_noise.centered);
    let z = run_with(1, true);
    assert!(z.2 < 0.005 && z.2 > 0.004 && z.3 >= -0.005 && z.3 < -0.004);
}

#[test]
fn burst_disturbance_displaces_the_true_position_at_its_time() {
    let v = Vehicle::paper();
    let cfg = PlantConfig {
        disturbance: Some(DisturbanceConfig {
            time: 0.5,
            offset: [0.1, 0.0, 0.0],
            duration: Some(0.2),
            near: None,
        }),
        ..Default::default()
    };
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.18);
    let mut p = Plant::with_state(v.clone(), cfg, s);
    let hover = ActuatorCommand::hover(&v, 0.18);
    p.advance(&hover, 0.5);
    assert!(p.state().pos.x.abs() < 1e-9);
    p.step(&hover);
    assert!((p.state().pos.x - 0.1).abs() < 1e-9);
    assert!((p.disturbance_offset().x - 0.1).abs() < 1e-12);
    p.advance(&hover, 0.2);
    assert!(p.state().pos.x.abs() < 1e-9 && p.disturbance_offset().norm() < 1e-12);
}

#[test]
fn a_failed_motor_stops_and_the_vehicle_tips() {
    let v = Vehicle::paper();
    let cfg = PlantConfig {
        motor_failure: Some(MotorFailure {
            motor: 1,
            time: 0.1,
        }),
        ..Default::default()
    };
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -5.0), 0.18);
    let mut p = Plant::with_state(v.clone(), cfg, s);
    p.advance(&ActuatorCommand::hover(&v, 0.18), 0.3);
    let s = p.state();
    assert!(s.motor_speed[0] < 0.01 * v.hover_speed());
    // Motor 1 is the front one: losing it pitches the nose down.
    let (_, pitch, _) = s.euler();
    assert!(pitch < -0.05, "pitch {pitch}");
}

#[test]
fn wind_through_drag_pushes_a_hovering_vehicle_downwind() {
    let v = Vehicle::paper();
    let mut cfg = PlantConfig::default();
    cfg.drag.enabled = true;
    cfg.wind.enabled = true;
    cfg.wind.velocity = [0.0, 3.0, 0.0];
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -5.0), 0.18);
    let mut p = Plant::with_state(v.clone(), cfg, s);
    p.advance(&ActuatorCommand::hover(&v, 0.18), 0.3);
    assert!(p.state().vel.y > 0.05, "{}", p.state().vel);
    assert!(p.state().vel.x.abs() < 1e-3);
}

/// `disturbance.near`: the burst waits past its time until the vehicle is
/// within the radius of the point (a corridor entrance the plant cannot
/// know from a plan), then fires once, and returns after its duration.
#[test]
fn a_near_triggered_burst_waits_for_the_vehicle_to_arrive() {
    let v = Vehicle::paper();
    let cfg = PlantConfig {
        ground: false,
        disturbance: Some(DisturbanceConfig {
            near: Some(morphlink_sim::NearTrigger {
                point: [1.0, 0.0, -1.0],
                radius: 0.1,
            }),
            duration: Some(0.1),
            ..DisturbanceConfig::at(0.1, [0.0, 0.2, 0.0])
        }),
        ..Default::default()
    };
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.18);
    s.vel = Vector3::new(1.0, 0.0, 0.0);
    let mut p = Plant::with_state(v.clone(), cfg, s);
    let hover = ActuatorCommand::hover(&v, 0.18);
    p.advance(&hover, 0.85);
    assert_eq!(p.disturbance_time(), None, "still 0.15 m short at 0.85 s");
    assert!(p.state().pos.y.abs() < 1e-9);
    p.advance(&hover, 0.06);
    let fired = p.disturbance_time().expect("fired on arrival");
    assert!((0.899..=0.901).contains(&fired), "{fired}");
    assert!((p.state().pos.y - 0.2).abs() < 1e-6, "{}", p.state().pos);
    p.advance(&hover, 0.1);
    assert!(p.state().pos.y.abs() < 1e-6, "back after the duration");
    let bad = PlantConfig {
        disturbance: Some(DisturbanceConfig {
            near: Some(morphlink_sim::NearTrigger {
                point: [0.0; 3],
                radius: 0.0,
            }),
            ..DisturbanceConfig::at(1.0, [0.0; 3])
        }),
        ..Default::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .contains("near.radius"));
}

/// A vehicle file's `[plant]` model errors: its wind blows through the
/// drag model without any plant setting, and the arm sensor's bias is in
/// what the vehicle reports, not in the truth.
#[test]
fn a_vehicle_files_wind_and_arm_bias_reach_the_plant() {
    let mut v = Vehicle::paper();
    v.plant.wind = [0.0, 3.0, 0.0];
    v.plant.arm_sensor_bias = 0.005;
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -5.0), 0.18);
    let mut p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    assert!(p.config().drag.enabled && p.config().wind.enabled);
    p.advance(&ActuatorCommand::hover(&v, 0.15), 0.3);
    assert!(p.state().vel.y > 0.05, "{}", p.state().vel);
    let (truth, reported) = (p.state().arm, p.measured().arm);
    assert!(
        (reported - truth - 0.005).abs() < 1e-12,
        "{truth} {reported}"
    );
}

/// An independent fine-step integration: rotation matrix instead of
/// quaternion, 10 µs RK4, written from the equations, not from the plant.
fn reference(
    v: &Vehicle,
    s0: &PlantState,
    cmd: &ActuatorCommand,
    t_end: f64,
) -> (Vector3<f64>, Matrix3<f64>, f64) {
    #[derive(Clone, Copy)]
    struct S {
        p: Vector3<f64>,
        v: Vector3<f64>,
        r: Matrix3<f64>,
        w: Vector3<f64>,
        l: f64,
        ld: f64,
        m: Vector4<f64>,
    }
    fn add(a: &S, k: &S, h: f64) -> S {
        S {
            p: a.p + k.p * h,
            v: a.v + k.v * h,
            r: a.r + k.r * h,
            w: a.w + k.w * h,
            l: a.l + k.l * h,
            ld: a.ld + k.ld * h,
            m: a.m + k.m * h,
        }
    }
    let srv = ArmServo::new(v);
    let f = |s: &S, alpha: f64| -> S {
        let w2 = s.m.map(|x| x * x);
        let (kf, km, l) = (v.motor.k_f, v.motor.k_m, s.l);
        let thrust = kf * w2.sum();
        let tau = Vector3::new(
            kf * l * (w2[3] - w2[1]),
            kf * l * (w2[0] - w2[2]),
            km * (w2[0] - w2[1] + w2[2] - w2[3]),
        );
        let [ix, iy, iz] = v.body.inertia_body;
        let mp = v.body.motor_mass;
        let i = Vector3::new(
            ix + 2.0 * mp * l * l,
            iy + 2.0 * mp * l * l,
            iz + 4.0 * mp * l * l,
        );
        let idot = Vector3::new(4.0, 4.0, 8.0) * (mp * l * s.ld);
        let hw = s.w.cross(&i.component_mul(&s.w));
        let wd = (tau - hw - idot.component_mul(&s.w)).component_div(&i);
        let skew = Matrix3::new(0.0, -s.w.z, s.w.y, s.w.z, 0.0, -s.w.x, -s.w.y, s.w.x, 0.0);
        let acc = Vector3::new(0.0, 0.0, v.body.gravity) - s.r.column(2) * (thrust / v.body.mass);
        S {
            p: s.v,
            v: acc,
            r: s.r * skew,
            w: wd,
            l: s.ld,
            ld: v.servo.a * s.ld + v.servo.b * s.l + v.servo.c * alpha,
            m: (Vector4::from(cmd.motor_speed) - s.m) / v.motor.time_constant,
        }
    };
    let mut s = S {
        p: s0.pos,
        v: s0.vel,
        r: *s0.attitude.to_rotation_matrix().matrix(),
        w: s0.body_rate,
        l: s0.arm,
        ld: s0.arm_rate,
        m: Vector4::from(s0.motor_speed),
    };
    let mut alpha = s0.servo_angle;
    let outer = (t_end / 1e-3).round() as usize;
    let h = 1e-5;
    for _ in 0..outer {
        // The servo angle is slew-limited once per 1 ms control step.
        alpha = srv.slew(alpha, cmd.servo_angle, 1e-3);
        for _ in 0..100 {
            let k1 = f(&s, alpha);
            let k2 = f(&add(&s, &k1, h / 2.0), alpha);
            let k3 = f(&add(&s, &k2, h / 2.0), alpha);
            let k4 = f(&add(&s, &k3, h), alpha);
            let mut n = add(&s, &k1, h / 6.0);
            n = add(&n, &k2, h / 3.0);
            n = add(&n, &k3, h / 3.0);
            s = add(&n, &k4, h / 6.0);
        }
    }
    (s.p, s.r, s.l)
}

#[test]
fn a_tumbling_morphing_trajectory_matches_an_independent_fine_integration() {
    let v = Vehicle::paper();
    let mut s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -20.0), 0.18);
    s.body_rate = Vector3::new(0.3, -0.2, 0.1);
    s.vel = Vector3::new(0.5, 0.0, 0.0);
    let hs = v.hover_speed();
    let cmd = ActuatorCommand {
        motor_speed: [hs * 1.02, hs * 0.99, hs * 0.995, hs * 1.01],
        servo_angle: ArmServo::new(&v).static_angle(0.12),
    };
    let mut p = Plant::with_state(v.clone(), free_space(), s);
    p.advance(&cmd, 1.5);
    let (pos, rot, arm) = reference(&v, &s, &cmd, 1.5);
    let got = p.state();
    let err_pos = (got.pos - pos).norm();
    let err_rot = (got.attitude.to_rotation_matrix().matrix() - rot).norm();
    assert!(err_pos < 1e-6, "position error {err_pos}");
    assert!(err_rot < 1e-6, "attitude error {err_rot}");
    assert!((got.arm - arm).abs() < 1e-6);
    assert!(got.arm < 0.13, "the arm really moved");
    assert!(got.body_rate.norm() > 0.3, "it really rotated");
}

#[test]
fn attitude_controller_holds_hover_and_settles_a_roll_step_in_its_stated_time() {
    let v = Vehicle::paper();
    let mut p = hover_plant(0.18);
    let mut fc = AttitudeController::new(&v, AttitudeGains::default());
    let dt = 0.004;
    let servo = p.state().servo_angle;
    let level = UnitQuaternion::identity();
    let fly = |p: &mut Plant, fc: &mut AttitudeController, q: &UnitQuaternion<f64>, secs: f64| {
        let n = (secs / dt).round() as usize;
        let mut log = Vec::new();
        for _ in 0..n {
            let m = fc.update(p.state(), q, v.weight(), dt);
            p.advance(
                &ActuatorCommand {
                    motor_speed: m,
                    servo_angle: servo,
                },
                dt,
            );
            log.push((p.time(), p.state().euler().0));
        }
        log
    };
    fly(&mut p, &mut fc, &level, 1.0);
    assert!(p.state().euler().0.abs() < 1e-6 && p.state().body_rate.norm() < 1e-6);
    let step = 0.2;
    let target = UnitQuaternion::from_euler_angles(step, 0.0, 0.0);
    let t0 = p.time();
    let log = fly(&mut p, &mut fc, &target, 2.0);
    let ts = fc.settling_time();
    assert!(ts > 0.2 && ts < 1.0, "stated settling time {ts}");
    for (t, roll) in &log {
        if t - t0 >= ts {
            assert!((roll - step).abs() <= 0.02 * step, "t {t}: roll {roll}");
        }
    }
    // It took most of that time: the statement is not padded tenfold.
    let entered = log
        .iter()
        .find(|(_, r)| (r - step).abs() <= 0.02 * step)
        .unwrap()
        .0
        - t0;
    assert!(
        entered > 0.3 * ts,
        "entered the band at {entered}, stated {ts}"
    );
}

/// Process noise: the TRUE position and attitude take the draws, every
/// `interval` only, and the vehicle reports its truth.
#[test]
fn state_noise_displaces_the_truth_at_its_interval() {
    let v = Vehicle::paper();
    let mut cfg = free_space();
    cfg.state_noise.amplitude = 0.01;
    cfg.state_noise.centered = false;
    cfg.state_noise.interval = 0.004;
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.18);
    let mut p = Plant::with_state(v.clone(), cfg, s);
    let hover = ActuatorCommand::hover(&v, 0.18);
    let mut jumps = 0;
    let (mut prev, mut prev_vel) = (p.state().pos, p.state().vel);
    for k in 1..=400 {
        p.step(&hover);
        // Displacement beyond what the velocity carried the vehicle.
        let d = p.state().pos - prev - (p.state().vel + prev_vel) * (0.5 * 1e-3);
        (prev, prev_vel) = (p.state().pos, p.state().vel);
        assert_eq!(p.measured().pos, p.state().pos);
        if k % 4 == 0 {
            // One-sided: every draw pushes each axis by [0, 0.01).
            assert!(d.min() > -1e-8 && d.max() < 0.01 + 1e-8, "step {k}: {d:?}");
            jumps += 1;
        } else {
            assert!(d.norm() < 1e-8, "step {k}: {d:?}");
        }
    }
    assert_eq!(jumps, 100);
    // 100 draws of mean 0.005 rad per angle: about 0.5 rad.
    let (r, pi, y) = p.state().euler();
    assert!(r > 0.3 && pi > 0.3 && y > 0.3, "{r} {pi} {y}");
    let mut bad = PlantConfig::default();
    bad.state_noise.interval = 0.0;
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .contains("state_noise.interval"));
}
