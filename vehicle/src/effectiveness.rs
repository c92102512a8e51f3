//! The effectiveness matrix B(l) and control allocation.
//!
//! `[T, τx, τy, τz]ᵀ = B(l) · [ω1², ω2², ω3², ω4²]ᵀ` for the "+" frame of seed
//! eq. 6 (motor 1 front, 2 right, 3 back, 4 left, body FRD, thrust along −z):
//!
//! ```text
//!        ⎡ kF     kF     kF     kF  ⎤
//! B(l) = ⎢ 0    −kF·l    0    kF·l  ⎥   roll: left motor up, right down
//!        ⎢ kF·l   0    −kF·l    0   ⎥   pitch: front motor up
//!        ⎣ kM    −kM     kM    −kM  ⎦   yaw: 1 and 3 spin CCW from above
//! ```
//!
//! Only the roll and pitch rows depend on the arm length: shorter arms mean
//! less torque for the same speed difference, which is why the MPC's torque
//! bounds move with `l`.

use crate::Vehicle;
use nalgebra::{Matrix4, Vector3, Vector4};

/// B(l) for one arm length, with the motor limits it is used against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effectiveness {
    pub k_f: f64,
    pub k_m: f64,
    pub arm: f64,
    /// Squared speed limits, (rad/s)².
    pub w2_min: f64,
    pub w2_max: f64,
}

/// The outcome of a saturating allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    /// Squared motor speeds, within the limits.
    pub w2: Vector4<f64>,
    /// What B(l) gives for `w2`: the wrench actually produced.
    pub achieved: Vector4<f64>,
    /// Thrust had to be clipped into the motors' range.
    pub thrust_clipped: bool,
    /// Roll or pitch torque had to be reduced.
    pub tilt_clipped: bool,
    /// Yaw torque had to be reduced.
    pub yaw_clipped: bool,
}

impl Effectiveness {
    pub fn new(v: &Vehicle, arm: f64) -> Self {
        let (w2_min, w2_max) = v.speed_sq_range();
        Self {
            k_f: v.motor.k_f,
            k_m: v.motor.k_m,
            arm,
            w2_min,
            w2_max,
        }
    }

    /// The matrix itself.
    pub fn matrix(&self) -> Matrix4<f64> {
        let (f, m, fl) = (self.k_f, self.k_m, self.k_f * self.arm);
        #[rustfmt::skip]
        let b = Matrix4::new(
            f,   f,   f,   f,
            0.0, -fl, 0.0, fl,
            fl,  0.0, -fl, 0.0,
            m,   -m,  m,   -m,
        );
        b
    }

    /// ∂B/∂l: how the wrench changes with the arm at fixed motor speeds.
    pub fn matrix_arm_derivative(&self) -> Matrix4<f64> {
        let f = self.k_f;
        #[rustfmt::skip]
        let b = Matrix4::new(
            0.0, 0.0, 0.0, 0.0,
            0.0, -f,  0.0, f,
            f,   0.0, -f,  0.0,
            0.0, 0.0, 0.0, 0.0,
        );
        b
    }

    /// Wrench `[T, τx, τy, τz]` from squared motor speeds.
    pub fn wrench(&self, w2: &Vector4<f64>) -> Vector4<f64> {
        self.matrix() * w2
    }

    /// B(l)⁻¹ in closed form: squared speeds for a wrench, unsaturated.
    pub fn inverse(&self, wrench: &Vector4<f64>) -> Vector4<f64> {
        let base = wrench[0] / (4.0 * self.k_f);
        let roll = wrench[1] / (2.0 * self.k_f * self.arm);
        let pitch = wrench[2] / (2.0 * self.k_f * self.arm);
        let yaw = wrench[3] / (4.0 * self.k_m);
        Vector4::new(
            base + pitch + yaw,
            base - roll - yaw,
            base - pitch + yaw,
            base + roll - yaw,
        )
    }

    /// Thrust range of the four motors, N.
    pub fn thrust_range(&self) -> (f64, f64) {
        (4.0 * self.k_f * self.w2_min, 4.0 * self.k_f * self.w2_max)
    }

    /// The largest |τx|, |τy|, |τz| each reachable alone at thrust `t`
    /// (clipped into range), keeping the thrust exact. These are the torque
    /// bounds the attitude MPC uses; they shrink with the arm length.
    pub fn torque_limits(&self, thrust: f64) -> Vector3<f64> {
        let (tmin, tmax) = self.thrust_range();
        let base = thrust.clamp(tmin, tmax) / (4.0 * self.k_f);
        let margin = (base - self.w2_min).min(self.w2_max - base).max(0.0);
        Vector3::new(
            2.0 * self.k_f * self.arm * margin,
            2.0 * self.k_f * self.arm * margin,
            4.0 * self.k_m * margin,
        )
    }

    /// Saturating allocation with a fixed priority: thrust first, then roll
    /// and pitch (each reduced on its own motor pair), then yaw with whatever
    /// margin is left. Yaw goes first because losing it costs heading only,
    /// while losing thrust or tilt costs the path.
    pub fn allocate(&self, wrench: &Vector4<f64>) -> Allocation {
        let (tmin, tmax) = self.thrust_range();
        let t = if wrench[0].is_finite() {
            wrench[0]
        } else {
            0.5 * (tmin + tmax)
        };
        let t_sat = t.clamp(tmin, tmax);
        let thrust_clipped = (t_sat - t).abs() > 1e-12 * tmax;
        let base = t_sat / (4.0 * self.k_f);
        let margin = (base - self.w2_min).min(self.w2_max - base).max(0.0);

        let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
        let scale = 2.0 * self.k_f * self.arm;
        let roll = finite(wrench[1]) / scale;
        let pitch = finite(wrench[2]) / scale;
        let roll_s = roll.clamp(-margin, margin);
        let pitch_s = pitch.clamp(-margin, margin);
        let tilt_clipped = roll_s != roll || pitch_s != pitch;

        let mut w2 = Vector4::new(base + pitch_s, base - roll_s, base - pitch_s, base + roll_s);
        // Yaw adds +y to motors 1, 3 and −y to 2, 4: find the admissible y.
        let yaw = finite(wrench[3]) / (4.0 * self.k_m);
        let mut y_lo = f64::NEG_INFINITY;
        let mut y_hi = f64::INFINITY;
        for (i, s) in [1.0, -1.0, 1.0, -1.0].into_iter().enumerate() {
            let (a, b) = (self.w2_min - w2[i], self.w2_max - w2[i]);
            let (lo, hi) = if s > 0.0 { (a, b) } else { (-b, -a) };
            y_lo = y_lo.max(lo);
            y_hi = y_hi.min(hi);
        }
        let yaw_s = yaw.clamp(y_lo.min(0.0), y_hi.max(0.0));
        let yaw_clipped = yaw_s != yaw;
        w2 += Vector4::new(yaw_s, -yaw_s, yaw_s, -yaw_s);
        for x in w2.iter_mut() {
            // Round-off only: the construction keeps every entry in range.
            *x = x.clamp(self.w2_min, self.w2_max);
        }
        Allocation {
            w2,
            achieved: self.wrench(&w2),
            thrust_clipped,
            tilt_clipped,
            yaw_clipped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn eff(l: f64) -> Effectiveness {
        Vehicle::paper().effectiveness(l)
    }

    #[test]
    fn closed_form_inverse_is_the_matrix_inverse() {
        for l in [0.11, 0.145, 0.18] {
            let e = eff(l);
            let inv = e.matrix().try_inverse().unwrap();
            let w = Vector4::new(15.7, 0.1, -0.05, 0.01);
            assert!((inv * w - e.inverse(&w)).norm() < 1e-6 * e.inverse(&w).norm());
        }
    }

    #[test]
    fn shorter_arms_give_less_roll_torque_for_the_same_speeds() {
        let w2 = Vector4::new(170_000.0, 160_000.0, 170_000.0, 180_000.0);
        let long = eff(0.18).wrench(&w2);
        let short = eff(0.11).wrench(&w2);
        assert!((long[1] / short[1] - 0.18 / 0.11).abs() < 1e-12);
        assert_eq!(long[0], short[0]);
        assert_eq!(long[3], short[3]);
    }

    #[test]
    fn arm_derivative_matches_finite_difference() {
        let h = 1e-7;
        let d = (eff(0.15 + h).matrix() - eff(0.15 - h).matrix()) / (2.0 * h);
        assert!((d - eff(0.15).matrix_arm_derivative()).norm() < 1e-9);
    }

    #[test]
    fn torque_limits_are_reachable_and_tight() {
        let v = Vehicle::paper();
        let e = eff(0.14);
        let lim = e.torque_limits(v.weight());
        for axis in 0..3 {
            let mut w = Vector4::new(v.weight(), 0.0, 0.0, 0.0);
            w[axis + 1] = lim[axis];
            let a = e.allocate(&w);
            assert!(!a.tilt_clipped && !a.yaw_clipped && !a.thrust_clipped);
            assert!((a.achieved - w).norm() < 1e-9 * w.norm());
            w[axis + 1] = 1.01 * lim[axis];
            let a = e.allocate(&w);
            assert!(a.tilt_clipped || a.yaw_clipped);
        }
    }

    proptest! {
        #[test]
        fn allocation_inside_limits_reproduces_the_wrench(
            l in 0.11f64..0.18, tf in 0.7f64..1.3, r in -1.0f64..1.0, p in -1.0f64..1.0, y in -1.0f64..1.0
        ) {
            let v = Vehicle::paper();
            let e = eff(l);
            let t = tf * v.weight();
            let lim = e.torque_limits(t);
            // Split the margin so that the three together stay feasible.
            let w = Vector4::new(t, 0.45 * r * lim.x, 0.45 * p * lim.y, 0.1 * y * lim.z);
            let a = e.allocate(&w);
            prop_assert!(!a.thrust_clipped && !a.tilt_clipped && !a.yaw_clipped);
            prop_assert!((a.achieved - w).norm() <= 1e-9 * w.norm());
        }

        #[test]
        fn allocation_always_respects_the_speed_limits(
            l in 0.11f64..0.18, t in -50.0f64..50.0, r in -5.0f64..5.0, p in -5.0f64..5.0, y in -5.0f64..5.0
        ) {
            let e = eff(l);
            let a = e.allocate(&Vector4::new(t, r, p, y));
            for x in a.w2.iter() {
                prop_assert!(*x >= e.w2_min && *x <= e.w2_max);
            }
            // Thrust is kept whenever it is in range.
            let (tmin, tmax) = e.thrust_range();
            if t > tmin && t < tmax {
                prop_assert!((a.achieved[0] - t).abs() < 1e-9 * tmax);
            }
        }
    }

    #[test]
    fn nan_wrench_gives_a_safe_in_range_allocation() {
        let e = eff(0.18);
        let a = e.allocate(&Vector4::new(f64::NAN, f64::NAN, 1.0, f64::INFINITY));
        assert!(a
            .w2
            .iter()
            .all(|x| x.is_finite() && *x >= e.w2_min && *x <= e.w2_max));
    }
}
