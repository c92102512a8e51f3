//! Differential flatness of the morphing quadrotor (seed §2.2).
//!
//! The flat output is ξ = (x, y, z, ψ, l). Given its derivatives (position to
//! snap, yaw to ψ̈, arm to l̈) every state and input follows algebraically:
//! attitude, body rates and accelerations, thrust, torques (including the
//! İ(l)·ω term while the arms move), motor speeds through B(l)⁻¹, and the
//! servo angle through the inverse of seed eq. 8.
//!
//! NED world, FRD body: `m·p̈ = m·g·e3 − T·R·e3`, so the body z axis is
//! `z_b = (g·e3 − p̈)/‖g·e3 − p̈‖` and `T = m·‖g·e3 − p̈‖`. The body x axis is
//! chosen perpendicular to `y_c = (−sin ψ, cos ψ, 0)`, which makes ψ the ZYX
//! yaw MAVLink reports (the seed's construction with `x_c` gives ZXY angles).

use crate::{frames, ArmServo, Vehicle};
use nalgebra::{Matrix3, Vector3, Vector4};

/// The flat output and its derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FlatOutput {
    /// Position, velocity, acceleration, jerk, snap (NED).
    pub pos: [Vector3<f64>; 5],
    /// ψ, ψ̇, ψ̈.
    pub yaw: [f64; 3],
    /// l, l̇, l̈.
    pub arm: [f64; 3],
}

/// Every state and input implied by a flat output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatState {
    /// Body (FRD) → world (NED).
    pub rotation: Matrix3<f64>,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    /// Body rates p, q, r, rad/s.
    pub body_rate: Vector3<f64>,
    /// Body angular acceleration, rad/s².
    pub body_accel: Vector3<f64>,
    /// Total thrust, N.
    pub thrust: f64,
    /// Body torques τx, τy, τz, N·m.
    pub torque: Vector3<f64>,
    /// Squared motor speeds from B(l)⁻¹, unsaturated, (rad/s)².
    pub motor_w2: Vector4<f64>,
    /// Motor speeds, rad/s (√ of the squared speeds; NaN where negative).
    pub motor_speed: Vector4<f64>,
    /// Servo angle from the inverse of seed eq. 8, unsaturated, rad.
    pub servo_angle: f64,
}

/// Where the flatness map is singular.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FlatnessError {
    #[error("thrust vanishes (free fall): attitude undefined")]
    FreeFall,
    #[error("body z axis parallel to the heading axis: 90° tilt")]
    Sideways,
    #[error("non-finite input")]
    NotFinite,
}

impl FlatState {
    /// Map a flat output to the full state and inputs of vehicle `v`.
    pub fn from_flat(v: &Vehicle, f: &FlatOutput) -> Result<Self, FlatnessError> {
        let finite = f.pos.iter().all(|x| x.iter().all(|c| c.is_finite()))
            && f.yaw.iter().chain(f.arm.iter()).all(|c| c.is_finite());
        if !finite {
            return Err(FlatnessError::NotFinite);
        }
        let m = v.body.mass;
        let [_, _, acc, jerk, snap] = f.pos;
        let [psi, psi_d, psi_dd] = f.yaw;
        let [l, l_d, l_dd] = f.arm;

        // u = g·e3 − p̈ is the specific thrust vector along +z_body.
        let u = v.body.gravity * frames::down() - acc;
        let u_d = -jerk;
        let u_dd = -snap;
        let s = u.norm();
        if s < 1e-9 {
            return Err(FlatnessError::FreeFall);
        }
        let z = u / s;
        let s_d = u_d.dot(&z);
        let z_d = (u_d - s_d * z) / s;
        let z_dd = (u_dd - (u_dd.dot(&z) + u_d.dot(&z_d)) * z - 2.0 * s_d * z_d) / s;

        let y_c = Vector3::new(-psi.sin(), psi.cos(), 0.0);
        let xc = y_c.cross(&z);
        let n = xc.norm();
        if n < 1e-9 {
            return Err(FlatnessError::Sideways);
        }
        let x = xc / n;
        let y = z.cross(&x);
        let rotation = Matrix3::from_columns(&[x, y, z]);
        let (roll, pitch, yaw) = frames::euler_from_rotation(&rotation);

        // ω × z_b = ż_b with ω = p·x_b + q·y_b + r·z_b gives p and q; r
        // follows from the ZYX yaw rate.
        let p = -z_d.dot(&y);
        let q = z_d.dot(&x);
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let r = (psi_d * cp - q * sr) / cr;
        let omega_b = Vector3::new(p, q, r);
        let omega_w = rotation * omega_b;

        // Differentiate ω × z_b = ż_b once more: ω̇ × z_b = z̈_b − ω × ż_b.
        let k = z_dd - omega_w.cross(&z_d);
        let p_d = -k.dot(&y);
        let q_d = k.dot(&x);
        let roll_d = p + (q * sr + r * cr) * sp / cp;
        let pitch_d = q * cr - r * sr;
        let r_d = ((psi_dd * cp - psi_d * sp * pitch_d - q_d * sr - q * cr * roll_d) * cr
            + (psi_d * cp - q * sr) * sr * roll_d)
            / (cr * cr);
        let omega_d = Vector3::new(p_d, q_d, r_d);

        // d/dt(I·ω) + ω × I·ω = τ, with I = I(l) changing while the arms move.
        let inertia = v.inertia_diag(l);
        let inertia_d = v.inertia_rate_diag(l, l_d);
        let i_omega = inertia.component_mul(&omega_b);
        let torque = inertia.component_mul(&omega_d)
            + inertia_d.component_mul(&omega_b)
            + omega_b.cross(&i_omega);
        let thrust = m * s;

        let eff = v.effectiveness(l);
        let motor_w2 = eff.inverse(&Vector4::new(thrust, torque.x, torque.y, torque.z));
        let motor_speed = motor_w2.map(|w| if w >= 0.0 { w.sqrt() } else { f64::NAN });
        let servo_angle = ArmServo::new(v).angle_for(l, l_d, l_dd);

        Ok(Self {
            rotation,
            roll,
            pitch,
            yaw,
            body_rate: omega_b,
            body_accel: omega_d,
            thrust,
            torque,
            motor_w2,
            motor_speed,
            servo_angle,
        })
    }

    /// Tilt from vertical, rad.
    pub fn tilt(&self) -> f64 {
        frames::tilt(&self.rotation)
    }
}

/// The inputs a flat output needs (thrust, torques, motor speeds) with the
/// tilt as its cosine: what a limit check on a dense time grid reads,
/// computed without Euler angles. [`FlatState::from_flat`] goes through
/// atan2/asin and back through sin/cos of those angles; here the same
/// sines and cosines are read off the rotation's last row, so the results
/// agree with it to rounding (tested) at a fraction of the cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatInputs {
    /// cos(tilt) = R₃₃, the down component of the body z axis.
    pub cos_tilt: f64,
    /// Body rates p, q, r, rad/s.
    pub body_rate: Vector3<f64>,
    /// Body angular acceleration, rad/s².
    pub body_accel: Vector3<f64>,
    /// Total thrust, N.
    pub thrust: f64,
    /// Body torques τx, τy, τz (incl. İ(l)·ω), N·m.
    pub torque: Vector3<f64>,
    /// Squared motor speeds from B(l)⁻¹, unsaturated, (rad/s)².
    pub motor_w2: Vector4<f64>,
}

impl FlatInputs {
    /// The inputs `FlatState::from_flat(v, f)` would give, with the same
    /// errors on the same inputs.
    pub fn from_flat(v: &Vehicle, f: &FlatOutput) -> Result<Self, FlatnessError> {
        let finite = f.pos.iter().all(|x| x.iter().all(|c| c.is_finite()))
            && f.yaw.iter().chain(f.arm.iter()).all(|c| c.is_finite());
        if !finite {
            return Err(FlatnessError::NotFinite);
        }
        let [_, _, acc, jerk, snap] = f.pos;
        let [psi, psi_d, psi_dd] = f.yaw;
        let [l, l_d, _] = f.arm;

        let u = v.body.gravity * frames::down() - acc;
        let u_d = -jerk;
        let u_dd = -snap;
        let s = u.norm();
        if s < 1e-9 {
            return Err(FlatnessError::FreeFall);
        }
        let z = u / s;
        let s_d = u_d.dot(&z);
        let z_d = (u_d - s_d * z) / s;
        let z_dd = (u_dd - (u_dd.dot(&z) + u_d.dot(&z_d)) * z - 2.0 * s_d * z_d) / s;

        // ψ ≡ 0 (what the planner flies, on every point of its 1 ms
        // verification grid) has a closed form without the Euler angles.
        if psi == 0.0 && psi_d == 0.0 && psi_dd == 0.0 && z.z != 0.0 {
            return Self::at_zero_heading(v, l, l_d, s, z, z_d, z_dd);
        }
        let (s_psi, c_psi) = psi.sin_cos();
        let y_c = Vector3::new(-s_psi, c_psi, 0.0);
        let xc = y_c.cross(&z);
        let n = xc.norm();
        if n < 1e-9 {
            return Err(FlatnessError::Sideways);
        }
        let x = xc / n;
        let y = z.cross(&x);

        // ZYX: R₃₁ = −sin θ, R₃₂ = cos θ·sin φ, R₃₃ = cos θ·cos φ with
        // cos θ ≥ 0 (θ from asin), i.e. what sin/cos of atan2 and asin give.
        let sp = -x.z.clamp(-1.0, 1.0);
        let cp = (y.z * y.z + z.z * z.z).sqrt();
        let (sr, cr) = if cp > 0.0 {
            (y.z / cp, z.z / cp)
        } else {
            // atan2(0, 0) = 0.
            (0.0, 1.0)
        };

        let p = -z_d.dot(&y);
        let q = z_d.dot(&x);
        let r = (psi_d * cp - q * sr) / cr;
        let omega_b = Vector3::new(p, q, r);
        let omega_w = x * p + y * q + z * r;

        let k = z_dd - omega_w.cross(&z_d);
        let p_d = -k.dot(&y);
        let q_d = k.dot(&x);
        let roll_d = p + (q * sr + r * cr) * sp / cp;
        let pitch_d = q * cr - r * sr;
        let r_d = ((psi_dd * cp - psi_d * sp * pitch_d - q_d * sr - q * cr * roll_d) * cr
            + (psi_d * cp - q * sr) * sr * roll_d)
            / (cr * cr);
        let omega_d = Vector3::new(p_d, q_d, r_d);
        Ok(Self::with_rates(v, l, l_d, s, z.z, omega_b, omega_d))
    }

    /// The rest of [`FlatInputs::from_flat`] for a constant heading ψ = 0
    /// (what the planner flies), from the thrust magnitude `s` = ‖u‖ and the
    /// body z axis with its derivatives. With ψ ≡ 0 the ZYX angles drop out
    /// in closed form: x_b = (z₃, 0, −z₁)/n and y_b = (−z₁z₂, n², −z₂z₃)/n
    /// with n = √(z₁² + z₃²) (= ‖y_c × z_b‖), so tan φ = −z₂/n and
    /// cos²φ = n²; the general formulas reduce to r = q·z₂/n, φ̇ = p (the
    /// q·sin φ + r·cos φ term vanishes) and ṙ = (q̇·z₂ − p·q/n)/n. The same
    /// quantities as the general path, to rounding, with one square root and
    /// no division by the Euler cosines. The caller excludes z₃ = 0, where
    /// the general path falls back to φ = 0.
    fn at_zero_heading(
        v: &Vehicle,
        l: f64,
        l_d: f64,
        s: f64,
        z: Vector3<f64>,
        z_d: Vector3<f64>,
        z_dd: Vector3<f64>,
    ) -> Result<Self, FlatnessError> {
        let n = (z.z * z.z + z.x * z.x).sqrt();
        if n < 1e-9 {
            return Err(FlatnessError::Sideways);
        }
        let inv_n = 1.0 / n;
        let x = Vector3::new(z.z * inv_n, 0.0, -z.x * inv_n);
        let y = Vector3::new(-z.x * z.y * inv_n, n, -z.y * z.z * inv_n);

        let p = -z_d.dot(&y);
        let q = z_d.dot(&x);
        let r = q * z.y * inv_n;
        let omega_b = Vector3::new(p, q, r);
        let omega_w = x * p + y * q + z * r;

        let k = z_dd - omega_w.cross(&z_d);
        let p_d = -k.dot(&y);
        let q_d = k.dot(&x);
        let r_d = (q_d * z.y - p * q * inv_n) * inv_n;
        let omega_d = Vector3::new(p_d, q_d, r_d);
        Ok(Self::with_rates(v, l, l_d, s, z.z, omega_b, omega_d))
    }

    /// Torques (Euler's equation with I(l) and İ(l)), thrust and squared
    /// motor speeds from the body rates and accelerations.
    fn with_rates(
        v: &Vehicle,
        l: f64,
        l_d: f64,
        s: f64,
        cos_tilt: f64,
        omega_b: Vector3<f64>,
        omega_d: Vector3<f64>,
    ) -> Self {
        let inertia = v.inertia_diag(l);
        let inertia_d = v.inertia_rate_diag(l, l_d);
        let i_omega = inertia.component_mul(&omega_b);
        let torque = inertia.component_mul(&omega_d)
            + inertia_d.component_mul(&omega_b)
            + omega_b.cross(&i_omega);
        let thrust = v.body.mass * s;
        let motor_w2 = v
            .effectiveness(l)
            .inverse(&Vector4::new(thrust, torque.x, torque.y, torque.z));
        Self {
            cos_tilt,
            body_rate: omega_b,
            body_accel: omega_d,
            thrust,
            torque,
            motor_w2,
        }
    }

    /// Tilt from vertical, rad (as [`FlatState::tilt`]).
    pub fn tilt(&self) -> f64 {
        self.cos_tilt.clamp(-1.0, 1.0).acos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth test trajectory with non-trivial derivatives of every order.
    fn flat_at(t: f64) -> FlatOutput {
        let w = [1.3, 0.9, 1.7];
        let amp = [2.0, 1.5, 0.4];
        let mut pos = [Vector3::zeros(); 5];
        for axis in 0..3 {
            let (a, om) = (amp[axis], w[axis]);
            let ph = om * t + axis as f64;
            let vals = [
                a * ph.sin(),
                a * om * ph.cos(),
                -a * om * om * ph.sin(),
                -a * om.powi(3) * ph.cos(),
                a * om.powi(4) * ph.sin(),
            ];
            for (d, v) in vals.into_iter().enumerate() {
                pos[d][axis] = v;
            }
        }
        let yaw = [
            0.3 * (0.7 * t).sin(),
            0.21 * (0.7 * t).cos(),
            -0.147 * (0.7 * t).sin(),
        ];
        let arm = [
            0.145 + 0.03 * (2.0 * t).sin(),
            0.06 * (2.0 * t).cos(),
            -0.12 * (2.0 * t).sin(),
        ];
        FlatOutput { pos, yaw, arm }
    }

    #[test]
    fn flat_state_satisfies_the_forward_model() {
        let v = Vehicle::paper();
        let h = 1e-5;
        for &t in &[0.0, 0.37, 1.2, 2.9] {
            let f = flat_at(t);
            let st = FlatState::from_flat(&v, &f).unwrap();
            // Translational dynamics: p̈ = g·e3 − (T/m)·R·e3.
            let acc =
                v.body.gravity * frames::down() - st.thrust / v.body.mass * st.rotation.column(2);
            assert!((acc - f.pos[2]).norm() < 1e-10, "acc mismatch");
            assert!((st.yaw - f.yaw[0]).abs() < 1e-12);

            // Ṙ = R·[ω]×, by central differences.
            let rp = FlatState::from_flat(&v, &flat_at(t + h)).unwrap();
            let rm = FlatState::from_flat(&v, &flat_at(t - h)).unwrap();
            let r_dot = (rp.rotation - rm.rotation) / (2.0 * h);
            let skew = st.rotation.transpose() * r_dot;
            let omega = Vector3::new(skew[(2, 1)], skew[(0, 2)], skew[(1, 0)]);
            assert!(
                (omega - st.body_rate).norm() < 1e-6,
                "{omega} vs {}",
                st.body_rate
            );

            // ω̇ by central differences.
            let om_dot = (rp.body_rate - rm.body_rate) / (2.0 * h);
            assert!(
                (om_dot - st.body_accel).norm() < 1e-5,
                "{om_dot} vs {}",
                st.body_accel
            );

            // Euler's equation with I(l) and İ(l).
            let i = v.inertia_diag(f.arm[0]);
            let id = v.inertia_rate_diag(f.arm[0], f.arm[1]);
            let lhs = i.component_mul(&st.body_accel)
                + id.component_mul(&st.body_rate)
                + st.body_rate.cross(&i.component_mul(&st.body_rate));
            assert!((lhs - st.torque).norm() < 1e-12);

            // Motor speeds reproduce the wrench through B(l).
            let wrench = v.effectiveness(f.arm[0]).wrench(&st.motor_w2);
            assert!((wrench[0] - st.thrust).abs() < 1e-9);
            assert!((wrench.fixed_rows::<3>(1) - st.torque).norm() < 1e-9);

            // The servo angle produces the arm's acceleration.
            let s = ArmServo::new(&v);
            assert!((s.acceleration(f.arm[0], f.arm[1], st.servo_angle) - f.arm[2]).abs() < 1e-10);
        }
    }

    #[test]
    fn hover_is_level_at_hover_speed() {
        let v = Vehicle::paper();
        let f = FlatOutput {
            arm: [0.18, 0.0, 0.0],
            ..Default::default()
        };
        let st = FlatState::from_flat(&v, &f).unwrap();
        assert!(st.roll.abs() < 1e-15 && st.pitch.abs() < 1e-15);
        assert!((st.thrust - v.weight()).abs() < 1e-12);
        for w in st.motor_speed.iter() {
            assert!((w - v.hover_speed()).abs() < 1e-9);
        }
    }

    #[test]
    fn forward_acceleration_pitches_nose_down() {
        let v = Vehicle::paper();
        let mut f = FlatOutput {
            arm: [0.18, 0.0, 0.0],
            ..Default::default()
        };
        f.pos[2] = Vector3::new(2.0, 0.0, 0.0);
        let st = FlatState::from_flat(&v, &f).unwrap();
        assert!(st.pitch < 0.0 && st.roll.abs() < 1e-12);
        assert!((st.pitch + (2.0f64 / 9.81).atan()).abs() < 1e-12);
        f.pos[2] = Vector3::new(0.0, 2.0, 0.0);
        let st = FlatState::from_flat(&v, &f).unwrap();
        assert!(st.roll > 0.0);
    }

    #[test]
    fn singular_and_bad_inputs_are_errors_not_panics() {
        let v = Vehicle::paper();
        let mut f = FlatOutput::default();
        f.pos[2] = Vector3::new(0.0, 0.0, 9.81);
        assert_eq!(FlatState::from_flat(&v, &f), Err(FlatnessError::FreeFall));
        f.pos[2] = Vector3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(FlatState::from_flat(&v, &f), Err(FlatnessError::NotFinite));
    }

    #[test]
    fn flat_inputs_agree_with_the_full_flat_state() {
        let v = Vehicle::paper();
        let close = |a: f64, b: f64, scale: f64| (a - b).abs() <= 1e-12 * scale.max(1.0);
        let mut checked = 0;
        for j in 0..400 {
            let t = j as f64 * 0.0371;
            let mut f = flat_at(t);
            // Half of the points at ψ = 0 (the planner's heading) with its
            // rates, the other half with a turning heading.
            if j % 2 == 0 {
                f.yaw = [0.0, 0.0, 0.0];
            }
            let (full, fast) = (FlatState::from_flat(&v, &f), FlatInputs::from_flat(&v, &f));
            let (Ok(full), Ok(fast)) = (full, fast) else {
                assert_eq!(full.err(), fast.err());
                continue;
            };
            checked += 1;
            assert_eq!(fast.cos_tilt, full.rotation[(2, 2)]);
            assert_eq!(fast.tilt(), full.tilt());
            assert_eq!(fast.thrust, full.thrust);
            for i in 0..3 {
                assert!(close(
                    fast.body_rate[i],
                    full.body_rate[i],
                    full.body_rate.norm()
                ));
                assert!(close(
                    fast.body_accel[i],
                    full.body_accel[i],
                    full.body_accel.norm()
                ));
                assert!(close(fast.torque[i], full.torque[i], full.torque.norm()));
            }
            for i in 0..4 {
                assert!(close(
                    fast.motor_w2[i],
                    full.motor_w2[i],
                    full.motor_w2.norm()
                ));
            }
        }
        assert!(checked > 350);
        let mut f = FlatOutput::default();
        f.pos[2] = Vector3::new(0.0, 0.0, 9.81);
        assert_eq!(FlatInputs::from_flat(&v, &f), Err(FlatnessError::FreeFall));
        f.pos[2] = Vector3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(FlatInputs::from_flat(&v, &f), Err(FlatnessError::NotFinite));
    }
}
