//! What is done to the vehicle from outside its loop: the configured
//! position burst and motor failure, fired when their time comes, and the
//! wind.

use super::Plant;
use nalgebra::Vector3;

impl Plant {
    /// When the configured disturbance fired, s (`None`: not yet).
    pub fn disturbance_time(&self) -> Option<f64> {
        self.disturbance_fired
    }

    /// Total position displacement injected by disturbances so far, m.
    pub fn disturbance_offset(&self) -> Vector3<f64> {
        self.disturbance_offset
    }

    /// Displace the true position now (seed §4.3's burst, applied by hand).
    /// A vehicle resting on the ground is not pushed into it; a crashed one
    /// is not moved at all.
    pub fn apply_position_disturbance(&mut self, offset: Vector3<f64>) {
        if !offset.iter().all(|x| x.is_finite()) || self.crash.is_some() {
            return;
        }
        self.state.pos += offset;
        self.disturbance_offset += offset;
        if self.cfg.ground && self.state.pos.z > 0.0 {
            self.state.pos.z = 0.0;
        }
        if self.state.on_ground && self.state.pos.z < 0.0 {
            self.state.on_ground = false;
        }
    }

    /// Stop motor `motor` (1–4) for good. Other numbers are ignored.
    pub fn fail_motor(&mut self, motor: usize) {
        if (1..=4).contains(&motor) {
            self.failed[motor - 1] = true;
        }
    }

    /// Which motors have failed.
    pub fn failed_motors(&self) -> [bool; 4] {
        self.failed
    }

    pub(super) fn scheduled_events(&mut self) {
        // Events fire at the first step whose start time reaches them.
        let t = self.state.t + 1e-9;
        if let Some(f) = self.cfg.motor_failure {
            if t >= f.time {
                self.fail_motor(f.motor);
            }
        }
        if let Some(d) = self.cfg.disturbance.clone() {
            let near = d
                .near
                .is_none_or(|n| (self.state.pos - Vector3::from(n.point)).norm() <= n.radius);
            if self.disturbance_stage == 0 && t >= d.time && near {
                self.disturbance_stage = 1;
                self.disturbance_fired = Some(self.state.t);
                self.apply_position_disturbance(d.offset());
            }
            if let (Some(dur), Some(fired)) = (d.duration, self.disturbance_fired) {
                if self.disturbance_stage == 1 && t >= fired + dur {
                    self.disturbance_stage = 2;
                    self.apply_position_disturbance(-d.offset());
                }
            }
        }
    }

    pub(super) fn wind_step(&mut self, dt: f64) -> Vector3<f64> {
        let w = self.cfg.wind.clone();
        if !w.enabled {
            return Vector3::zeros();
        }
        let std = w.gust_std;
        if std.iter().any(|s| *s > 0.0) {
            // Exact discretisation of the Gauss–Markov process, stationary
            // standard deviation `std`.
            let a = (-dt / w.gust_time_constant).exp();
            let b = (1.0 - a * a).sqrt();
            for (i, s) in std.iter().enumerate() {
                let n = self.gaussian();
                self.gust[i] = a * self.gust[i] + b * s * n;
            }
        }
        Vector3::from(w.velocity) + self.gust
    }
}
