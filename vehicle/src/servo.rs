//! The arm servo of seed eq. 8: `l̈ = a·l̇ + b·l + c·α`.
//!
//! Forward: the arm's acceleration for a servo angle α. Inverse: the angle
//! that gives a wanted `(l, l̇, l̈)` (what the planner's arm profile asks
//! for), saturated to the servo's angle range and slew rate.

use crate::Vehicle;

/// The servo model of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmServo {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub angle_min: f64,
    pub angle_max: f64,
    pub angle_rate_max: f64,
    /// Hard stops of the arm, m.
    pub arm_min: f64,
    pub arm_max: f64,
}

/// A servo angle command and whether it had to be limited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoCommand {
    pub angle: f64,
    pub saturated: bool,
}

impl ArmServo {
    pub fn new(v: &Vehicle) -> Self {
        let s = &v.servo;
        Self {
            a: s.a,
            b: s.b,
            c: s.c,
            angle_min: s.angle_min,
            angle_max: s.angle_max,
            angle_rate_max: s.angle_rate_max,
            arm_min: v.arm.min,
            arm_max: v.arm.max,
        }
    }

    /// l̈ for the current arm state and angle (forward model).
    pub fn acceleration(&self, l: f64, l_dot: f64, angle: f64) -> f64 {
        self.a * l_dot + self.b * l + self.c * angle
    }

    /// The angle that produces `l̈` at `(l, l̇)`, unsaturated (inverse model).
    pub fn angle_for(&self, l: f64, l_dot: f64, l_ddot: f64) -> f64 {
        (l_ddot - self.a * l_dot - self.b * l) / self.c
    }

    /// The angle that holds `l` at rest.
    pub fn static_angle(&self, l: f64) -> f64 {
        self.angle_for(l, 0.0, 0.0)
    }

    /// Arm length held at rest by `angle`: the static gain −c/b times α.
    pub fn static_arm(&self, angle: f64) -> f64 {
        -self.c / self.b * angle
    }

    /// Inverse model with the angle range applied.
    pub fn command(&self, l: f64, l_dot: f64, l_ddot: f64) -> ServoCommand {
        let raw = self.angle_for(l, l_dot, l_ddot);
        let raw = if raw.is_finite() {
            raw
        } else if l.is_finite() {
            self.static_angle(l.clamp(self.arm_min, self.arm_max))
        } else {
            // Nothing sensible was asked: hold the arm fully out (nominal).
            self.static_angle(self.arm_max)
        };
        let angle = raw.clamp(self.angle_min, self.angle_max);
        ServoCommand {
            angle,
            saturated: angle != raw,
        }
    }

    /// Apply the slew-rate limit to go from `previous` toward `target` in `dt`.
    pub fn slew(&self, previous: f64, target: f64, dt: f64) -> f64 {
        let step = self.angle_rate_max * dt;
        (previous + (target - previous).clamp(-step, step)).clamp(self.angle_min, self.angle_max)
    }

    /// Undamped natural frequency √(−b), rad/s.
    pub fn natural_frequency(&self) -> f64 {
        (-self.b).sqrt()
    }

    /// Damping ratio −a / (2 ω_n).
    pub fn damping(&self) -> f64 {
        -self.a / (2.0 * self.natural_frequency())
    }

    /// 2 % settling time of the linear step response, s (4 / (ζ ω_n) for
    /// an under-damped servo; the slower pole for an over-damped one).
    pub fn settling_time(&self) -> f64 {
        let (wn, z) = (self.natural_frequency(), self.damping());
        if z < 1.0 {
            4.0 / (z * wn)
        } else {
            let slow = wn * (z - (z * z - 1.0).sqrt());
            4.0 / slow
        }
    }

    /// Exact step response of the linear servo from rest at `l0` to the arm
    /// length `l1` (angle stepped to `static_angle(l1)` at t = 0), for
    /// under-damped constants. Used to check integrators against eq. 8.
    pub fn step_response(&self, l0: f64, l1: f64, t: f64) -> f64 {
        let (wn, z) = (self.natural_frequency(), self.damping());
        let e = l0 - l1;
        if z < 1.0 {
            let wd = wn * (1.0 - z * z).sqrt();
            l1 + e * (-z * wn * t).exp() * ((wd * t).cos() + z * wn / wd * (wd * t).sin())
        } else {
            // Critically or over-damped: two real poles (repeated at ζ = 1).
            let r = (z * z - 1.0).sqrt();
            if r < 1e-9 {
                l1 + e * (-wn * t).exp() * (1.0 + wn * t)
            } else {
                let (p1, p2) = (-wn * (z - r), -wn * (z + r));
                l1 + e * (p2 * (p1 * t).exp() - p1 * (p2 * t).exp()) / (p2 - p1)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_then_forward_gives_the_wanted_acceleration() {
        let s = ArmServo::new(&Vehicle::paper());
        for (l, ld, ldd) in [(0.18, 0.0, 0.0), (0.15, -0.05, -0.2), (0.11, 0.02, 0.3)] {
            let cmd = s.command(l, ld, ldd);
            assert!(!cmd.saturated);
            assert!((s.acceleration(l, ld, cmd.angle) - ldd).abs() < 1e-12);
        }
    }

    #[test]
    fn static_angle_holds_the_arm_and_the_range_covers_the_arm_range() {
        let v = Vehicle::paper();
        let s = ArmServo::new(&v);
        for l in [v.arm.min, v.arm.nominal, v.arm.max] {
            let a = s.static_angle(l);
            assert!(a >= s.angle_min && a <= s.angle_max);
            assert!((s.static_arm(a) - l).abs() < 1e-12);
            assert!(s.acceleration(l, 0.0, a).abs() < 1e-12);
        }
    }

    #[test]
    fn commands_beyond_the_servo_are_saturated_not_passed_on() {
        let s = ArmServo::new(&Vehicle::paper());
        let c = s.command(0.11, -1.0, -100.0);
        assert!(c.saturated && c.angle == s.angle_min);
        let c = s.command(f64::NAN, 0.0, 0.0);
        assert!(c.angle.is_finite());
        let a = s.slew(1.8, 1.1, 0.01);
        assert!((a - (1.8 - 0.08)).abs() < 1e-12);
    }

    #[test]
    fn step_response_matches_eq8_integrated_finely() {
        let s = ArmServo::new(&Vehicle::paper());
        let angle = s.static_angle(0.12);
        let (mut l, mut ld, dt) = (0.18, 0.0, 1e-5);
        let mut t = 0.0;
        while t < 0.3 {
            // Semi-implicit Euler at 10 µs is accurate to ~1e-6 here.
            ld += dt * s.acceleration(l, ld, angle);
            l += dt * ld;
            t += dt;
        }
        assert!((l - s.step_response(0.18, 0.12, t)).abs() < 1e-5);
        assert!(
            (s.step_response(0.18, 0.12, s.settling_time()) - 0.12).abs() <= 0.02 * 0.06 + 1e-9
        );
    }
}
