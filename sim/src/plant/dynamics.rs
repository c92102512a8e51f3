//! The body's derivative: the rotors' wrench through B(l), Euler's
//! equations with I(l) and İ, and the optional drag.

use super::integrator::{Body, QUAT, RATE, VEL};
use super::Plant;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// What the body's derivative takes from the actuators at one stage time.
/// Euler's equations are divided through by I(l) here, once, rather than at
/// each use: per body axis ω̇_x = τ_x/I_x − (I_z − I_y)/I_x·ω_y·ω_z − İ_x/I_x·ω_x.
#[derive(Clone, Copy)]
pub(super) struct StageInput {
    /// Arm length within the stops, for the drag model.
    arm: f64,
    motor_speed: [f64; 4],
    /// T/m, m/s².
    thrust_per_mass: f64,
    /// τ/I per axis.
    torque_per_inertia: [f64; 3],
    /// (I_z − I_y)/I_x, (I_x − I_z)/I_y, (I_y − I_x)/I_z.
    gyro: [f64; 3],
    /// İ/I per axis.
    inertia_rate_per_inertia: [f64; 3],
    /// 1/I per axis, for the drag moment.
    inv_inertia: [f64; 3],
}

/// B(l)·[ω₁², …, ω₄²] = [T, τx, τy, τz], the rows of
/// `Effectiveness::matrix` without its zero entries (the unit test
/// `wrench_is_the_effectiveness_matrix` holds it to the vehicle crate's).
#[inline(always)]
pub(super) fn wrench(k_f: f64, k_m: f64, l: f64, w: &[f64; 4]) -> (f64, Vector3<f64>) {
    let [a, b, c, d] = w.map(|s| s * s);
    let fl = k_f * l;
    let thrust = k_f * ((a + b) + (c + d));
    (
        thrust,
        Vector3::new(fl * (d - b), fl * (a - c), k_m * ((a + c) - (b + d))),
    )
}

/// Rotor positions in the body frame at arm length `l` ("+" frame: 1 front,
/// 2 right, 3 back, 4 left).
pub fn rotor_positions(l: f64) -> [Vector3<f64>; 4] {
    [
        Vector3::new(l, 0.0, 0.0),
        Vector3::new(0.0, l, 0.0),
        Vector3::new(-l, 0.0, 0.0),
        Vector3::new(0.0, -l, 0.0),
    ]
}

impl Plant {
    /// The actuators' part of the derivative at arm `l` (stops applied
    /// here), arm rate `l_dot`, rotor speeds `w`.
    #[inline(always)]
    pub(super) fn stage_input(&self, l: f64, l_dot: f64, w: [f64; 4]) -> StageInput {
        let v = &self.vehicle;
        let l = l.clamp(v.arm.min, v.arm.max);
        let (thrust, torque) = wrench(v.motor.k_f, v.motor.k_m, l, &w);
        let i = v.inertia_diag(l);
        let i_dot = v.inertia_rate_diag(l, l_dot);
        let inv = [1.0 / i.x, 1.0 / i.y, 1.0 / i.z];
        StageInput {
            arm: l,
            motor_speed: w,
            thrust_per_mass: thrust / v.body.mass,
            torque_per_inertia: [torque.x * inv[0], torque.y * inv[1], torque.z * inv[2]],
            gyro: [
                (i.z - i.y) * inv[0],
                (i.x - i.z) * inv[1],
                (i.y - i.x) * inv[2],
            ],
            inertia_rate_per_inertia: [i_dot.x * inv[0], i_dot.y * inv[1], i_dot.z * inv[2]],
            inv_inertia: inv,
        }
    }

    /// The body's state derivative with the actuators at `u`:
    ///
    /// ```text
    /// v̇ = g·e3 − (T/m)·R·e3 (+ drag/m),  q̇ = ½ q ⊗ (0, ω),
    /// ω̇ = I⁻¹·(τ − ω × I·ω − İ·ω (+ drag moment))
    /// ```
    #[inline(always)]
    pub(super) fn body_deriv<const DRAG: bool>(
        &self,
        b: &Body,
        u: &StageInput,
        wind: &Vector3<f64>,
    ) -> Body {
        let (qw, qi, qj, qk) = (b[QUAT], b[QUAT + 1], b[QUAT + 2], b[QUAT + 3]);
        let (wx, wy, wz) = (b[RATE], b[RATE + 1], b[RATE + 2]);
        // R·e3 straight from the (not quite unit, mid-step) quaternion,
        // divided by its squared norm: cheaper than normalising and rotating.
        let (ww, ii, jj, kk) = (qw * qw, qi * qi, qj * qj, qk * qk);
        let s = u.thrust_per_mass / (ww + ii + jj + kk);
        let s2 = -2.0 * s;
        let mut acc = [
            s2 * (qi * qk + qw * qj),
            s2 * (qj * qk - qw * qi),
            self.vehicle.body.gravity - s * ((ww + kk) - (ii + jj)),
        ];
        let [tx, ty, tz] = u.torque_per_inertia;
        let [gx, gy, gz] = u.gyro;
        let [dx, dy, dz] = u.inertia_rate_per_inertia;
        let mut omega_dot = [
            tx - gx * (wy * wz) - dx * wx,
            ty - gy * (wz * wx) - dy * wy,
            tz - gz * (wx * wy) - dz * wz,
        ];
        if DRAG {
            let q = Quaternion::new(qw, qi, qj, qk);
            let vel = Vector3::new(b[VEL], b[VEL + 1], b[VEL + 2]);
            let mut moment = Vector3::zeros();
            let f = self.drag(
                q,
                vel,
                Vector3::new(wx, wy, wz),
                u.arm,
                &u.motor_speed,
                wind,
                &mut moment,
            ) / self.vehicle.body.mass;
            for i in 0..3 {
                acc[i] += f[i];
                omega_dot[i] += moment[i] * u.inv_inertia[i];
            }
        }
        let (hx, hy, hz) = (0.5 * wx, 0.5 * wy, 0.5 * wz);
        [
            b[VEL],
            b[VEL + 1],
            b[VEL + 2],
            acc[0],
            acc[1],
            acc[2],
            -(qi * hx + qj * hy + qk * hz),
            qw * hx + qj * hz - qk * hy,
            qw * hy - qi * hz + qk * hx,
            qw * hz + qi * hy - qj * hx,
            omega_dot[0],
            omega_dot[1],
            omega_dot[2],
        ]
    }

    /// Drag force (world) at attitude `q` (not quite unit mid-step),
    /// velocity `vel`, rates `omega`, arm `l`, rotor speeds `w`; the rotors'
    /// drag moments are added to `torque` (body). Out of line so the
    /// drag-free derivative stays lean.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn drag(
        &self,
        q: Quaternion<f64>,
        vel: Vector3<f64>,
        omega: Vector3<f64>,
        l: f64,
        w: &[f64; 4],
        wind: &Vector3<f64>,
        torque: &mut Vector3<f64>,
    ) -> Vector3<f64> {
        let rot = UnitQuaternion::from_quaternion(q);
        let air_b = rot.inverse() * (vel - wind);
        let c = &self.cfg.drag.body;
        let mut f_b = -Vector3::new(c[0] * air_b.x, c[1] * air_b.y, c[2] * air_b.z);
        for (i, r) in rotor_positions(l).iter().enumerate() {
            let vr = air_b + omega.cross(r);
            let k = self.cfg.drag.rotor * w[i] / self.hover_speed;
            let f = -k * Vector3::new(vr.x, vr.y, 0.0);
            f_b += f;
            *torque += r.cross(&f);
        }
        rot * f_b
    }
}
