use super::dynamics::wrench;
use super::integrator::{ArmFlow, MotorStages};
use morphlink_vehicle::{ArmServo, Vehicle};
use nalgebra::Vector4;

#[test]
fn motor_stages_are_rk4s_stages_on_the_lag() {
    let v = Vehicle::paper();
    let tau = v.motor.time_constant;
    for dt in [1e-3, 4e-3, 1e-2] {
        let r = MotorStages::new(dt, tau);
        for (w0, cmd) in [(0.0, 2000.0), (1500.0, 0.0), (1234.5, 1300.0)] {
            // RK4 written out on τ·ω̇ = cmd − ω.
            let f = |w: f64| (cmd - w) / tau;
            let k1 = f(w0);
            let w2 = w0 + 0.5 * dt * k1;
            let k2 = f(w2);
            let w3 = w0 + 0.5 * dt * k2;
            let k3 = f(w3);
            let w4 = w0 + dt * k3;
            let k4 = f(w4);
            let end = w0 + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            let e = w0 - cmd;
            let got = [r.stage[0], r.stage[1], r.stage[2], r.step].map(|f| cmd + e * f);
            for (g, want) in got.iter().zip([w2, w3, w4, end]) {
                assert!((g - want).abs() < 1e-12 * 2000.0, "dt {dt}: {g} vs {want}");
            }
        }
    }
}

#[test]
fn arm_flow_is_the_servo_step_response() {
    let v = Vehicle::paper();
    let servo = ArmServo::new(&v);
    let (l0, l1) = (0.18, 0.12);
    for t in [5e-4, 1e-3, 0.05, 0.3] {
        let (l, l_dot) = ArmFlow::new(&servo, t).arm(l0, 0.0, servo.static_angle(l1));
        let want = servo.step_response(l0, l1, t);
        assert!((l - want).abs() < 1e-13, "t {t}: {l} vs {want}");
        // The rate by a central difference of the closed form.
        let h = 1e-7;
        let rate =
            (servo.step_response(l0, l1, t + h) - servo.step_response(l0, l1, t - h)) / (2.0 * h);
        assert!((l_dot - rate).abs() < 1e-6, "t {t}: {l_dot} vs {rate}");
    }
    // Held at its static angle, an arm at rest stays put.
    let (l, l_dot) = ArmFlow::new(&servo, 1e-3).arm(0.15, 0.0, servo.static_angle(0.15));
    assert!((l - 0.15).abs() < 1e-15 && l_dot.abs() < 1e-12);
}

#[test]
fn wrench_is_the_effectiveness_matrix() {
    let v = Vehicle::paper();
    let (lo, hi) = v.speed_range();
    let speeds = [
        [0.0; 4],
        [lo, hi, 0.5 * (lo + hi), v.hover_speed()],
        [hi, 0.0, lo, 1234.567],
        [v.hover_speed(); 4],
    ];
    for l in [v.arm.min, 0.1234, v.arm.max] {
        for w in &speeds {
            let w2 = Vector4::from(*w).map(|s| s * s);
            let want = v.effectiveness(l).wrench(&w2);
            let (thrust, torque) = wrench(v.motor.k_f, v.motor.k_m, l, w);
            let got = [thrust, torque.x, torque.y, torque.z];
            // Summed in another order: equal to rounding of the largest term.
            let scale =
                [v.motor.k_f, v.motor.k_f * l, v.motor.k_f * l, v.motor.k_m].map(|k| k * hi * hi);
            for i in 0..4 {
                assert!(
                    (got[i] - want[i]).abs() <= 4.0 * f64::EPSILON * scale[i],
                    "l {l}, w {w:?}, row {i}: {} vs {}",
                    got[i],
                    want[i]
                );
            }
            // A hover is torque-free exactly, not just to rounding.
            if w.iter().all(|s| *s == w[0]) {
                assert_eq!([got[1], got[2], got[3]], [0.0; 3]);
            }
        }
    }
}
