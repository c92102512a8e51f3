//! The checks a [`ControlConfig`] passes before a controller is built, and
//! the error naming the setting that failed.

use super::mpc::MpcError;
use super::{ControlConfig, ObserverConfig};

/// Why a controller could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("{name} must be finite and > 0 (got {value})")]
    Rate { name: &'static str, value: f64 },
    #[error("attitude rate {attitude} Hz must be an integer multiple of the position rate {position} Hz")]
    RateRatio { attitude: f64, position: f64 },
    #[error("median window must be odd and in 1..=63 (got {0})")]
    MedianWindow(usize),
    #[error("torque_step_fraction must be in (0, 1] (got {0})")]
    TorqueStep(f64),
    #[error("attitude_lag_s must be finite and > 0 (got {0:?})")]
    Lag([f64; 2]),
    #[error("fc_loop gains must be finite and > 0 (got {0:?})")]
    FcLoop([f64; 2]),
    #[error("feedforward_lead_s must be finite and ≥ 0 (got {0:?})")]
    Lead([f64; 2]),
    #[error("position_error_max must be finite and > 0 (got {0})")]
    ErrorMax(f64),
    #[error("position_jump_m must be finite and > 0 (got {0})")]
    Jump(f64),
    #[error("tilt_rate_max must be finite and > 0 (got {0})")]
    TiltRate(f64),
    #[error("attitude_priority must be in [0, 1) (got {0})")]
    AttitudePriority(f64),
    #[error("disturbance_observer needs a finite bandwidth > 0 and max_accel ≥ 0 (got {0:?})")]
    Observer(ObserverConfig),
    #[error("thrust_headroom must be in [0, 0.5) (got {0})")]
    ThrustHeadroom(f64),
    #[error("thrust_headroom_tracking must be in [0, thrust_headroom] (got {0})")]
    ThrustHeadroomTracking(f64),
    #[error(transparent)]
    Mpc(#[from] MpcError),
}

impl ControlConfig {
    /// Check the settings; returns the number of attitude steps per
    /// position step.
    pub fn validate(&self) -> Result<usize, ControlError> {
        for (name, value) in [
            ("position_rate_hz", self.position_rate_hz),
            ("attitude_rate_hz", self.attitude_rate_hz),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ControlError::Rate { name, value });
            }
        }
        let ratio = self.attitude_rate_hz / self.position_rate_hz;
        let k = ratio.round();
        if k < 1.0 || (ratio - k).abs() > 1e-9 * ratio {
            return Err(ControlError::RateRatio {
                attitude: self.attitude_rate_hz,
                position: self.position_rate_hz,
            });
        }
        if let Some(w) = self.median_filter {
            if w % 2 == 0 || w == 0 || w > 63 {
                return Err(ControlError::MedianWindow(w));
            }
        }
        if !(self.torque_step_fraction > 0.0 && self.torque_step_fraction <= 1.0) {
            return Err(ControlError::TorqueStep(self.torque_step_fraction));
        }
        if !(self.thrust_headroom >= 0.0 && self.thrust_headroom < 0.5) {
            return Err(ControlError::ThrustHeadroom(self.thrust_headroom));
        }
        if let Some(h) = self.thrust_headroom_tracking {
            if !(h >= 0.0 && h <= self.thrust_headroom) {
                return Err(ControlError::ThrustHeadroomTracking(h));
            }
        }
        if let Some(l) = self.attitude_lag_s {
            if l.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(ControlError::Lag(l));
            }
        }
        if let Some(g) = self.fc_loop {
            if g.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(ControlError::FcLoop(g));
            }
        }
        if let Some(a) = self.attitude_priority {
            if !(a.is_finite() && (0.0..1.0).contains(&a)) {
                return Err(ControlError::AttitudePriority(a));
            }
        }
        if let Some(o) = self.disturbance_observer {
            if !o.is_valid() {
                return Err(ControlError::Observer(o));
            }
        }
        if let Some(j) = self.position_jump_m {
            if !(j.is_finite() && j > 0.0) {
                return Err(ControlError::Jump(j));
            }
        }
        if let Some(m) = self.position_error_max {
            if !(m.is_finite() && m > 0.0) {
                return Err(ControlError::ErrorMax(m));
            }
        }
        if let Some(r) = self.tilt_rate_max {
            if !(r.is_finite() && r > 0.0) {
                return Err(ControlError::TiltRate(r));
            }
        }
        if let Some(l) = self.feedforward_lead_s {
            if l.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(ControlError::Lead(l));
            }
        }
        if let Some(ny) = self.position_ny {
            if self.nu == 0 || self.nu > ny {
                return Err(MpcError::Horizon { ny, nu: self.nu }.into());
            }
        }
        for ny in [self.attitude_ny, self.yaw_ny].into_iter().flatten() {
            if self.nu == 0 || self.nu > ny {
                return Err(MpcError::Horizon { ny, nu: self.nu }.into());
            }
        }
        if self.nu == 0 || self.nu > self.ny {
            return Err(MpcError::Horizon {
                ny: self.ny,
                nu: self.nu,
            }
            .into());
        }
        Ok(k as usize)
    }
}
