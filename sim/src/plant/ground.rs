//! Ground contact: touch-downs, landings and lift-offs, and the crash that
//! ends a flight.

use super::Plant;
use nalgebra::{UnitQuaternion, Vector3, Vector4};

/// One touch-down on the ground, as it hit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Touchdown {
    /// Simulated time, s.
    pub t: f64,
    /// Impact speed (norm of the velocity), m/s.
    pub speed: f64,
    /// Its vertical part, m/s (down positive).
    pub vertical_speed: f64,
    /// Tilt, roll, pitch at contact, rad.
    pub tilt: f64,
    pub roll: f64,
    pub pitch: f64,
    /// Beyond the configured [`crate::config::CrashLimits`].
    pub crashed: bool,
}

impl Plant {
    /// Touch-downs since the start (take-offs and landings included).
    pub fn touchdowns(&self) -> u64 {
        self.touchdowns
    }

    /// The latest touch-down, as it hit.
    pub fn last_touchdown(&self) -> Option<Touchdown> {
        self.last_touchdown
    }

    /// The crash, if a touch-down exceeded the crash limits: the vehicle
    /// has stayed where and as it hit since.
    pub fn crash(&self) -> Option<Touchdown> {
        self.crash
    }

    /// Ground contact after a step: touch-down is inelastic. Within the
    /// crash limits it leaves the vehicle level at its heading and it lifts
    /// off again when the thrust exceeds the weight (a landing); beyond
    /// them (a crash) the vehicle stays where and as it hit, for good: a
    /// real one would not take off again either.
    pub(super) fn contact(&mut self) {
        if !self.cfg.ground {
            return;
        }
        let v = &self.vehicle;
        let s = &mut self.state;
        if s.on_ground {
            if self.crash.is_some() {
                return;
            }
            let w2 = Vector4::from(s.motor_speed).map(|w| w * w);
            let thrust = v.effectiveness(s.arm).wrench(&w2)[0];
            if thrust > v.weight() {
                s.on_ground = false;
            }
            return;
        }
        if s.pos.z >= 0.0 {
            let (roll, pitch, yaw) = s.euler();
            let (speed, tilt) = (s.vel.norm(), s.tilt());
            let lim = &self.cfg.crash;
            let td = Touchdown {
                t: s.t,
                speed,
                vertical_speed: s.vel.z,
                tilt,
                roll,
                pitch,
                crashed: speed > lim.speed || tilt > lim.tilt,
            };
            s.pos.z = 0.0;
            s.vel = Vector3::zeros();
            s.body_rate = Vector3::zeros();
            s.on_ground = true;
            if td.crashed {
                self.crash.get_or_insert(td);
            } else {
                s.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            }
            self.touchdowns += 1;
            self.last_touchdown = Some(td);
        }
    }
}
