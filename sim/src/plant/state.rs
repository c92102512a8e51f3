//! What crosses the plant's boundary: the actuator commands in, the true
//! state out.

use morphlink_vehicle::{frames, ArmServo, Vehicle};
use nalgebra::{UnitQuaternion, Vector3};

/// What the flight controller's outputs ask of the actuators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorCommand {
    /// Commanded motor speeds, rad/s. A value ≤ 0 stops the motor (disarmed,
    /// failed); any other value is clamped into the vehicle's speed range.
    /// Non-finite values keep the previous command.
    pub motor_speed: [f64; 4],
    /// Commanded servo angle, rad; clamped to the servo's angle range and
    /// slew-limited. Non-finite keeps the previous command.
    pub servo_angle: f64,
}

impl ActuatorCommand {
    /// All motors stopped, servo holding arm length `arm`.
    pub fn stopped(vehicle: &Vehicle, arm: f64) -> Self {
        Self {
            motor_speed: [0.0; 4],
            servo_angle: ArmServo::new(vehicle).static_angle(arm),
        }
    }

    /// All motors at hover speed, servo holding arm length `arm`.
    pub fn hover(vehicle: &Vehicle, arm: f64) -> Self {
        Self {
            motor_speed: [vehicle.hover_speed(); 4],
            servo_angle: ArmServo::new(vehicle).static_angle(arm),
        }
    }
}

/// The plant's true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Simulated time, s.
    pub t: f64,
    /// Position, local NED, m.
    pub pos: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub vel: Vector3<f64>,
    /// Body (FRD) → world (NED).
    pub attitude: UnitQuaternion<f64>,
    /// Body rates p, q, r, rad/s.
    pub body_rate: Vector3<f64>,
    /// Arm length, m (what the vehicle measures and reports).
    pub arm: f64,
    /// Arm rate, m/s.
    pub arm_rate: f64,
    /// Servo angle actually reached (after the slew limit), rad.
    pub servo_angle: f64,
    /// Motor speeds, rad/s.
    pub motor_speed: [f64; 4],
    /// Resting on the ground (held by it; no falling through z = 0).
    pub on_ground: bool,
}

impl PlantState {
    /// ZYX Euler angles (roll, pitch, yaw), rad.
    pub fn euler(&self) -> (f64, f64, f64) {
        frames::euler_from_rotation(self.attitude.to_rotation_matrix().matrix())
    }

    /// Angle of the body's z axis from the vertical, rad (0 level, π upside down).
    pub fn tilt(&self) -> f64 {
        let z = self.attitude * Vector3::z();
        z.z.clamp(-1.0, 1.0).acos()
    }
}
