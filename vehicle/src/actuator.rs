//! How motor speeds, thrust and the arm servo are scaled on MAVLink, shared by
//! the service (which sends) and the SITL (which obeys), so both sides use
//! one copy of each scaling.
//!
//! - Motors (`direct` mode): `SET_ACTUATOR_CONTROL_TARGET`, group 0,
//!   `controls[0..4]` = motors 1–4, each in −1..1 mapped linearly onto the
//!   squared speed range [ω_min², ω_max²] (thrust is linear in ω², so −1 is
//!   all motors at minimum and +1 at maximum).
//! - Arm servo (both modes): `SET_ACTUATOR_CONTROL_TARGET`, group 2,
//!   `controls[0]` in −1..1 mapped linearly onto [angle_min, angle_max].
//! - Thrust (`attitude` mode): `SET_ATTITUDE_TARGET.thrust` in 0..1 mapped
//!   linearly onto the motors' real thrust range [T_min, T_max]; with hover at
//!   the middle of the ω² range, hover is 0.5.

use crate::Vehicle;

/// Actuator-control group for the motors.
pub const MOTOR_GROUP: u8 = 0;
/// Actuator-control group for the arm servo (controls[0]).
pub const SERVO_GROUP: u8 = 2;

/// The scalings of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorScaling {
    w2_min: f64,
    w2_max: f64,
    angle_min: f64,
    angle_max: f64,
    thrust_min: f64,
    thrust_max: f64,
}

impl ActuatorScaling {
    pub fn new(v: &Vehicle) -> Self {
        let (w2_min, w2_max) = v.speed_sq_range();
        let (thrust_min, thrust_max) = v.thrust_range();
        Self {
            w2_min,
            w2_max,
            angle_min: v.servo.angle_min,
            angle_max: v.servo.angle_max,
            thrust_min,
            thrust_max,
        }
    }

    /// Motor speed (rad/s) → control in −1..1.
    pub fn motor_to_control(&self, speed: f64) -> f32 {
        to_unit(speed * speed, self.w2_min, self.w2_max) as f32
    }

    /// Control in −1..1 (clamped; NaN → minimum) → motor speed, rad/s.
    pub fn control_to_motor(&self, control: f32) -> f64 {
        from_unit(control as f64, self.w2_min, self.w2_max).sqrt()
    }

    /// Servo angle (rad) → control in −1..1.
    pub fn servo_to_control(&self, angle: f64) -> f32 {
        to_unit(angle, self.angle_min, self.angle_max) as f32
    }

    /// Control in −1..1 (clamped; NaN → minimum) → servo angle, rad.
    pub fn control_to_servo(&self, control: f32) -> f64 {
        from_unit(control as f64, self.angle_min, self.angle_max)
    }

    /// Thrust (N) → normalized thrust in 0..1.
    pub fn thrust_to_normalized(&self, thrust: f64) -> f32 {
        ((thrust - self.thrust_min) / (self.thrust_max - self.thrust_min)).clamp(0.0, 1.0) as f32
    }

    /// Normalized thrust in 0..1 (clamped; NaN → 0) → thrust, N.
    pub fn normalized_to_thrust(&self, normalized: f32) -> f64 {
        let u = if normalized.is_finite() {
            (normalized as f64).clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.thrust_min + u * (self.thrust_max - self.thrust_min)
    }
}

fn to_unit(x: f64, lo: f64, hi: f64) -> f64 {
    (2.0 * (x - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0)
}

fn from_unit(u: f64, lo: f64, hi: f64) -> f64 {
    let u = if u.is_finite() {
        u.clamp(-1.0, 1.0)
    } else {
        -1.0
    };
    lo + 0.5 * (u + 1.0) * (hi - lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalings_round_trip_and_hover_is_the_middle() {
        let v = Vehicle::paper();
        let s = ActuatorScaling::new(&v);
        let w = v.hover_speed();
        assert!(s.motor_to_control(w).abs() < 1e-6);
        assert!((s.control_to_motor(s.motor_to_control(420.0)) - 420.0).abs() < 1e-3);
        assert!((s.thrust_to_normalized(v.weight()) - 0.5).abs() < 1e-6);
        assert!((s.normalized_to_thrust(0.5) - v.weight()).abs() < 1e-4);
        let a = 1.5;
        assert!((s.control_to_servo(s.servo_to_control(a)) - a).abs() < 1e-6);
        assert!(s.control_to_motor(f32::NAN).is_finite());
        assert_eq!(s.control_to_servo(7.0), v.servo.angle_max);
    }
}
