//! What enters the controller: the state estimate.

use nalgebra::{UnitQuaternion, Vector3};

/// The state estimate the controller acts on (world NED, body FRD).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t: f64,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    /// Body → world (MAVLink's NED → body quaternion).
    pub attitude: UnitQuaternion<f64>,
    pub body_rate: Vector3<f64>,
    pub arm: f64,
    pub arm_rate: f64,
}

impl Estimate {
    pub fn is_finite(&self) -> bool {
        self.pos
            .iter()
            .chain(self.vel.iter())
            .chain(self.body_rate.iter())
            .all(|v| v.is_finite())
            && self.attitude.coords.iter().all(|v| v.is_finite())
            && self.arm.is_finite()
            && self.arm_rate.is_finite()
            && self.t.is_finite()
    }
}
