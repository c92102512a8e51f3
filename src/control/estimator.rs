//! The pilot's state estimator: the complementary filter of
//! `morphlink_sim::estimator` (one copy, shared with the SITL's FC) driven
//! by the measurements the pilot is fed ([`StateEstimator`]), and the arm
//! rate from arm-length samples.

use nalgebra::Vector3;

use super::Estimate;
pub use morphlink_sim::estimator::{Complementary, Filter, Measurement};

/// The complementary filter driven by time-stamped measurements: the one
/// estimator of `morphlink sim` (every plant step) and of the service
/// (every FC ATTITUDE).
#[derive(Debug, Clone, PartialEq)]
pub struct StateEstimator {
    /// `None`: no filtering, the measurements are the estimate.
    time_constant: Option<f64>,
    filter: Option<Filter>,
}

impl StateEstimator {
    pub fn new(time_constant: Option<f64>) -> Self {
        Self {
            time_constant,
            filter: None,
        }
    }

    /// Forget the state: the next measurement starts the filter afresh.
    pub fn reset(&mut self) {
        self.filter = None;
    }

    /// Take over `other`'s filter state (keeping this time constant).
    pub fn keep_state(&mut self, other: &StateEstimator) {
        self.filter = other.filter.clone();
        if let (Some(tau), Some(f)) = (self.time_constant, self.filter.as_mut()) {
            f.set_time_constant(tau);
        }
        if self.time_constant.is_none() {
            self.filter = None;
        }
    }

    /// The filtered position, once started.
    pub fn position(&self) -> Option<Vector3<f64>> {
        self.filter.as_ref().map(Filter::position)
    }

    /// Advance to `m` ([`Filter::step`]; where it cannot step, the filter
    /// restarts at the measurement). Returns the estimate at `m.t`.
    pub fn update(&mut self, m: &Measurement) -> Estimate {
        let (pos, attitude) = match self.time_constant {
            Some(tau) => {
                let stepped = self.filter.as_mut().is_some_and(|f| f.step(m));
                if !stepped {
                    self.filter = Some(Filter::start(m, tau));
                }
                let f = self.filter.as_ref().expect("just set");
                (f.position(), f.attitude())
            }
            None => (m.pos, m.attitude),
        };
        Estimate {
            t: m.t,
            pos,
            vel: m.vel,
            attitude,
            body_rate: m.body_rate,
            arm: m.arm,
            arm_rate: m.arm_rate,
        }
    }
}

/// An arm-length sample with the rate since the previous one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    /// Length, m.
    pub len: f64,
    /// Rate, m/s (finite difference of the samples).
    pub rate: f64,
    /// Time of the sample, ms on the FC's clock.
    pub t_ms: u32,
}

impl ArmSample {
    /// The sample `len` at `t_ms` after `prev`: the rate from the two (the
    /// previous rate if no time passed; 0 for the first).
    pub fn next(prev: Option<ArmSample>, len: f64, t_ms: u32) -> ArmSample {
        let rate = match prev {
            Some(p) if t_ms > p.t_ms => (len - p.len) / ((t_ms - p.t_ms) as f64 / 1000.0),
            Some(p) => p.rate,
            None => 0.0,
        };
        ArmSample { len, rate, t_ms }
    }
}
