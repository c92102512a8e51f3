//! Noise: on the measurements the vehicle reports, on the true state
//! (process noise), and the Gaussian draws of the motor noise and gusts.

use super::{Plant, PlantState};
use nalgebra::{UnitQuaternion, Vector3};
use rand::RngExt;

impl Plant {
    /// The state as the vehicle reports it: the true state plus the
    /// configured measurement noise on position and roll/pitch/yaw (the
    /// draw of the latest step) and the vehicle file's arm-sensor bias.
    /// Without either this is the true state.
    pub fn measured(&self) -> PlantState {
        let mut s = self.state;
        s.arm += self.vehicle.plant.arm_sensor_bias;
        if self.cfg.measurement_noise.amplitude > 0.0 {
            let n = &self.noise;
            s.pos += Vector3::new(n[0], n[1], n[2]);
            let (r, p, y) = s.euler();
            s.attitude = UnitQuaternion::from_euler_angles(r + n[3], p + n[4], y + n[5]);
        }
        s
    }

    /// Process noise: displace the true position and attitude every
    /// `state_noise.interval` (see [`crate::StateNoiseConfig`]).
    pub(super) fn state_noise_step(&mut self) {
        let cfg = self.cfg.state_noise.clone();
        if cfg.amplitude <= 0.0 {
            return;
        }
        let every = ((cfg.interval / self.cfg.dt).round() as u64).max(1);
        if self.steps % every != 0 {
            return;
        }
        let shift = if cfg.centered { 0.5 } else { 0.0 };
        let mut n = [0.0; 6];
        for v in n.iter_mut() {
            let u: f64 = self.rng.random();
            *v = cfg.amplitude * (u - shift);
        }
        self.state.pos += Vector3::new(n[0], n[1], n[2]);
        let (r, p, y) = self.state.euler();
        self.state.attitude = UnitQuaternion::from_euler_angles(r + n[3], p + n[4], y + n[5]);
    }

    pub(super) fn draw_measurement_noise(&mut self) {
        let cfg = &self.cfg.measurement_noise;
        if cfg.amplitude <= 0.0 {
            return;
        }
        let (a, shift) = (cfg.amplitude, if cfg.centered { 0.5 } else { 0.0 });
        for i in 0..6 {
            let u: f64 = self.rng.random();
            self.noise[i] = a * (u - shift);
        }
    }

    /// Standard normal draw (Box–Muller; rand_distr is not a dependency).
    pub(super) fn gaussian(&mut self) -> f64 {
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
