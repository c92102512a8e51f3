//! The fixed step: the state packed into one array, the arm's exact flow,
//! the motors' RK4 stages in closed form, and RK4 on the body.

use super::Plant;
use morphlink_vehicle::ArmServo;
use nalgebra::{Matrix2, Matrix3, Quaternion, UnitQuaternion, Vector2, Vector3};

// Integrated state: pos 0..3, vel 3..6, quaternion (w, i, j, k) 6..10,
// body rate 10..13, arm 13, arm rate 14, motor speeds 15..19. Plain arrays:
// RK4's stage sums are then loops the compiler vectorises, with no
// temporaries to zero.
pub(super) const N: usize = 19;
pub(super) type X = [f64; N];
pub(super) const POS: usize = 0;
pub(super) const VEL: usize = 3;
pub(super) const QUAT: usize = 6;
pub(super) const RATE: usize = 10;
pub(super) const ARM: usize = 13;
pub(super) const ARM_RATE: usize = 14;
pub(super) const MOTOR: usize = 15;
/// The body's part of the state, x[0..13]: position, velocity, attitude,
/// rates (same indices).
pub(super) const BODY: usize = 13;
pub(super) type Body = [f64; BODY];

/// The exact solution of the arm's linear dynamics (seed eq. 8) over a
/// fraction of the step with the servo angle held.
#[derive(Debug, Clone, Copy)]
pub(super) struct ArmFlow {
    /// (l, l̇)(t) = `phi`·(l, l̇)(0) + `gamma`·α.
    pub(super) phi: Matrix2<f64>,
    pub(super) gamma: Vector2<f64>,
}

impl ArmFlow {
    /// Over `t` seconds.
    pub(super) fn new(servo: &ArmServo, t: f64) -> Self {
        // e^(M t) of the augmented system d/dt (l, l̇, α) = M·(l, l̇, α) with
        // α held gives Φ and Γ at once.
        #[rustfmt::skip]
        let m = Matrix3::new(
            0.0,     1.0,     0.0,
            servo.b, servo.a, servo.c,
            0.0,     0.0,     0.0,
        );
        let e = (m * t).exp();
        Self {
            phi: e.fixed_view::<2, 2>(0, 0).into_owned(),
            gamma: e.fixed_view::<2, 1>(0, 2).into_owned(),
        }
    }

    pub(super) fn arm(&self, l: f64, l_dot: f64, angle: f64) -> (f64, f64) {
        let y = self.phi * Vector2::new(l, l_dot) + self.gamma * angle;
        (y.x, y.y)
    }
}

/// RK4 on the motor lag τ_m·ω̇ = ω_cmd − ω with the command held, in closed
/// form: with e = ω − ω_cmd at the start of the step and z = h/τ_m, stage s
/// is at ω_cmd + e·`stage[s − 2]` and the step ends at ω_cmd + e·`step`
/// (1 − z + z²/2 − z³/6 + z⁴/24, RK4's polynomial for e^(−z)). The same
/// numbers as RK4's stages, without their per-stage arithmetic.
#[derive(Debug, Clone, Copy)]
pub(super) struct MotorStages {
    pub(super) stage: [f64; 3],
    pub(super) step: f64,
}

impl MotorStages {
    pub(super) fn new(dt: f64, time_constant: f64) -> Self {
        let z = dt / time_constant;
        let r2 = 1.0 - 0.5 * z;
        let r3 = 1.0 - 0.5 * z * r2;
        let r4 = 1.0 - z * r3;
        Self {
            stage: [r2, r3, r4],
            step: 1.0 - z / 6.0 * (1.0 + 2.0 * (r2 + r3) + r4),
        }
    }
}

/// Inputs held over one step.
#[derive(Clone, Copy)]
pub(super) struct Hold {
    pub(super) motor_cmd: [f64; 4],
    pub(super) servo_angle: f64,
    pub(super) wind: Vector3<f64>,
}

impl Plant {
    pub(super) fn pack(&self) -> X {
        let s = &self.state;
        let q = s.attitude.quaternion();
        let (p, v, w, m) = (&s.pos, &s.vel, &s.body_rate, &s.motor_speed);
        [
            p.x, p.y, p.z, v.x, v.y, v.z, q.w, q.i, q.j, q.k, w.x, w.y, w.z, s.arm, s.arm_rate,
            m[0], m[1], m[2], m[3],
        ]
    }

    pub(super) fn unpack(&mut self, x: &X, servo_angle: f64) {
        let s = &mut self.state;
        s.pos = Vector3::new(x[POS], x[POS + 1], x[POS + 2]);
        s.vel = Vector3::new(x[VEL], x[VEL + 1], x[VEL + 2]);
        s.attitude = UnitQuaternion::from_quaternion(Quaternion::new(
            x[QUAT],
            x[QUAT + 1],
            x[QUAT + 2],
            x[QUAT + 3],
        ));
        s.body_rate = Vector3::new(x[RATE], x[RATE + 1], x[RATE + 2]);
        s.arm = x[ARM];
        s.arm_rate = x[ARM_RATE];
        // Hard stops: inelastic, the arm stops at the stop.
        let (lo, hi) = (self.vehicle.arm.min, self.vehicle.arm.max);
        if s.arm >= hi {
            s.arm = hi;
            s.arm_rate = s.arm_rate.min(0.0);
        } else if s.arm <= lo {
            s.arm = lo;
            s.arm_rate = s.arm_rate.max(0.0);
        }
        for i in 0..4 {
            s.motor_speed[i] = x[MOTOR + i].max(0.0);
        }
        s.servo_angle = servo_angle;
    }

    /// One step of the 19 states with `h` held: the arm exactly, the body
    /// and the motors by RK4 with the arm's values at the stage times.
    #[inline(always)]
    pub(super) fn rk4<const DRAG: bool>(&self, x: &X, h: &Hold, dt: f64) -> X {
        let mut next = *x;
        let (l0, ld0) = (x[ARM], x[ARM_RATE]);
        let (l_mid, ld_mid) = self.half_step.arm(l0, ld0, h.servo_angle);
        let (l_end, ld_end) = self.full_step.arm(l0, ld0, h.servo_angle);
        next[ARM] = l_end;
        next[ARM_RATE] = ld_end;

        // Motor lag, τ_m·ω̇ = ω_cmd − ω: RK4's stage speeds, each the command
        // plus the current offset from it times a fixed factor.
        let r = &self.motor_stages;
        let cmd = &h.motor_cmd;
        let w1 = [x[MOTOR], x[MOTOR + 1], x[MOTOR + 2], x[MOTOR + 3]];
        let e: [f64; 4] = std::array::from_fn(|i| w1[i] - cmd[i]);
        let at = |f: f64| -> [f64; 4] { std::array::from_fn(|i| cmd[i] + e[i] * f) };
        let (w2, w3, w4) = (at(r.stage[0]), at(r.stage[1]), at(r.stage[2]));
        next[MOTOR..MOTOR + 4].copy_from_slice(&at(r.step));
        if self.state.on_ground {
            // Held by the ground: no translation or rotation this step.
            return next;
        }

        // (The I(l) parts of the two mid stages are the same computation,
        // which the compiler does once.)
        let u1 = self.stage_input(l0, ld0, w1);
        let u2 = self.stage_input(l_mid, ld_mid, w2);
        let u3 = self.stage_input(l_mid, ld_mid, w3);
        let u4 = self.stage_input(l_end, ld_end, w4);
        let b0: Body = std::array::from_fn(|i| x[i]);
        // The position feeds no derivative: its stage values are not formed.
        let stage = |k: &Body, c: f64| -> Body {
            std::array::from_fn(|i| if i < VEL { b0[i] } else { b0[i] + k[i] * c })
        };
        let k1 = self.body_deriv::<DRAG>(&b0, &u1, &h.wind);
        let k2 = self.body_deriv::<DRAG>(&stage(&k1, 0.5 * dt), &u2, &h.wind);
        let k3 = self.body_deriv::<DRAG>(&stage(&k2, 0.5 * dt), &u3, &h.wind);
        let k4 = self.body_deriv::<DRAG>(&stage(&k3, dt), &u4, &h.wind);
        let h6 = dt / 6.0;
        for i in 0..BODY {
            next[i] = b0[i] + (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) * h6;
        }
        next
    }
}
