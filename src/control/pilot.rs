//! One pilot for every flight: the estimator, the reference governor, the
//! [`Controller`] and the actuator scaling, as `morphlink sim`
//! (`flight::fly`) and the service (`morphlink serve`) both fly them.
//!
//! The caller feeds measurements ([`Pilot::observe`], as often as it has
//! them: every plant step in `sim`, every FC ATTITUDE in the service) and
//! asks for a control step ([`Pilot::step`]) on the reference; the step
//! returns the controller's output, the plan clock the governor chose and
//! the commands in the FC's normalised units.

pub mod record;

use morphlink_vehicle::{ActuatorScaling, Vehicle};

use super::estimator::{Measurement, StateEstimator};
use super::governor::{GovernorConfig, GovernorError, PlanClock, ReferenceGovernor};
use super::{ControlConfig, ControlError, ControlOutput, Controller, Estimate};
use crate::planner::trajectory::Trajectory;
pub use record::StepRecord;

/// How the pilot flies.
#[derive(Debug, Clone, PartialEq)]
pub struct PilotConfig {
    pub control: ControlConfig,
    /// Time constant (s) of the complementary filter; `None`: the raw
    /// measurements are flown on.
    pub estimator_time_constant: Option<f64>,
    /// The reference governor; `None`: the plan is flown on time.
    pub governor: Option<GovernorConfig>,
}

/// Why a pilot could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PilotError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Governor(#[from] GovernorError),
    #[error("estimator time constant must be finite and > 0 (got {0})")]
    Estimator(f64),
}

/// The commands of one step in the FC's normalised units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuators {
    /// Motor commands, -1..1 (Direct mode).
    pub motors: [f32; 4],
    /// Arm servo command, -1..1.
    pub servo: f32,
    /// Collective thrust, 0..1 (Attitude mode).
    pub thrust: f32,
}

/// One control step: what the controller did, on which plan clock, and
/// the commands to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PilotStep {
    /// The estimate flown on, in the reference's time base (`t` = τ).
    pub estimate: Estimate,
    pub clock: PlanClock,
    pub output: ControlOutput,
    pub actuators: Actuators,
}

/// Estimator + governor + controller + actuator scaling.
#[derive(Debug, Clone)]
pub struct Pilot {
    controller: Controller,
    /// The controller as built: what a restart starts from.
    fresh: Controller,
    estimator: StateEstimator,
    governor: Option<ReferenceGovernor>,
    governor_cfg: Option<GovernorConfig>,
    scaling: ActuatorScaling,
    /// The vehicle flown (its flatness map gives the record's reference attitude).
    vehicle: Vehicle,
    /// The estimate after the last measurement.
    estimate: Option<Estimate>,
}

impl Pilot {
    /// A pilot for `vehicle`; the governor watches no entrance until
    /// [`Pilot::set_entrances`].
    pub fn new(vehicle: &Vehicle, cfg: PilotConfig) -> Result<Self, PilotError> {
        if let Some(tc) = cfg.estimator_time_constant {
            if !(tc.is_finite() && tc > 0.0) {
                return Err(PilotError::Estimator(tc));
            }
        }
        let controller = Controller::new(vehicle, cfg.control)?;
        let governor = match cfg.governor {
            Some(g) => Some(ReferenceGovernor::new(g, &[])?),
            None => None,
        };
        Ok(Self {
            fresh: controller.clone(),
            controller,
            estimator: StateEstimator::new(cfg.estimator_time_constant),
            governor,
            governor_cfg: cfg.governor,
            scaling: ActuatorScaling::new(vehicle),
            vehicle: vehicle.clone(),
            estimate: None,
        })
    }

    /// The corridor entrances (plan time, s) the governor guards, for a
    /// new reference: its clock starts on time.
    pub fn set_entrances(&mut self, entrances: &[f64]) -> Result<(), PilotError> {
        if let Some(g) = self.governor_cfg {
            self.governor = Some(ReferenceGovernor::new(g, entrances)?);
        }
        Ok(())
    }

    /// Advance the estimate to a measurement; the estimate at `m.t`.
    pub fn observe(&mut self, m: &Measurement) -> Estimate {
        let e = self.estimator.update(m);
        self.estimate = Some(e);
        e
    }

    /// The estimate after the last measurement.
    pub fn estimate(&self) -> Option<Estimate> {
        self.estimate
    }

    /// The filtered position, once the estimator has started.
    pub fn filtered_position(&self) -> Option<nalgebra::Vector3<f64>> {
        self.estimator.position()
    }

    /// Take over `other`'s estimate (a pilot rebuilt with new settings
    /// flies on from what the old one knew).
    pub fn keep_estimate(&mut self, other: &Pilot) {
        self.estimator.keep_state(&other.estimator);
        self.estimate = other.estimate;
    }

    /// Forget the estimate (the next measurement starts it afresh).
    pub fn reset_estimator(&mut self) {
        self.estimator.reset();
        self.estimate = None;
    }

    /// Start again from the controller as built (after a gap in the
    /// vehicle's state: nothing from before it is flown on).
    pub fn restart(&mut self) {
        self.controller = self.fresh.clone();
        self.reset_estimator();
    }

    /// One control step on `est` against `reference` at reference time `t`
    /// (the governor may hold the plan's clock behind it).
    pub fn step(&mut self, est: &Estimate, reference: &Trajectory, t: f64) -> PilotStep {
        let clock = match self.governor.as_mut() {
            Some(g) => g.clock_for(t, &est.pos, &est.vel, reference),
            None => PlanClock::on_time(t),
        };
        let estimate = Estimate {
            t: clock.tau,
            ..*est
        };
        let output = self.controller.step_governed(&estimate, reference, &clock);
        let s = &self.scaling;
        let actuators = Actuators {
            motors: output.motor_speed.map(|w| s.motor_to_control(w)),
            servo: s.servo_to_control(output.servo_angle),
            thrust: s.thrust_to_normalized(output.thrust),
        };
        PilotStep {
            estimate,
            clock,
            output,
            actuators,
        }
    }

    /// The log record of `step`, flown at time `t` on `reference`.
    pub fn record(&self, t: f64, step: &PilotStep, reference: &Trajectory) -> StepRecord {
        StepRecord::of_step(&self.vehicle, reference, t, step)
    }

    /// Move the governor's clock on by `dt` (s), after a step.
    pub fn advance(&mut self, dt: f64) {
        if let Some(g) = self.governor.as_mut() {
            g.advance(dt);
        }
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    pub fn governor(&self) -> Option<&ReferenceGovernor> {
        self.governor.as_ref()
    }

    pub fn scaling(&self) -> &ActuatorScaling {
        &self.scaling
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn hover(t: f64, pos: Vector3<f64>) -> Measurement {
        Measurement {
            t,
            attitude: UnitQuaternion::identity(),
            body_rate: Vector3::zeros(),
            pos,
            vel: Vector3::zeros(),
            pos_t: t,
            arm: 0.18,
            arm_rate: 0.0,
        }
    }

    #[test]
    fn the_filter_averages_a_jump_and_a_restart_takes_the_measurement() {
        let v = Vehicle::paper();
        let cfg = PilotConfig {
            control: ControlConfig::default(),
            estimator_time_constant: Some(0.2),
            governor: None,
        };
        let mut p = Pilot::new(&v, cfg).unwrap();
        let at = Vector3::new(1.0, 0.0, -1.0);
        assert_eq!(p.observe(&hover(0.0, at)).pos, at);
        // A 0.1 m jump in the fix moves the estimate by dt/τ of it.
        let e = p.observe(&hover(0.004, at + Vector3::new(0.1, 0.0, 0.0)));
        assert!((e.pos.x - 1.002).abs() < 1e-9, "{}", e.pos.x);
        // After a gap longer than the filter integrates over: the fix.
        let e = p.observe(&hover(0.5, at + Vector3::new(0.1, 0.0, 0.0)));
        assert!((e.pos.x - 1.1).abs() < 1e-12);
        p.restart();
        assert!(p.estimate().is_none() && p.filtered_position().is_none());
    }

    #[test]
    fn a_bad_time_constant_is_refused() {
        let cfg = PilotConfig {
            control: ControlConfig::default(),
            estimator_time_constant: Some(0.0),
            governor: None,
        };
        let e = Pilot::new(&Vehicle::paper(), cfg).unwrap_err();
        assert_eq!(e, PilotError::Estimator(0.0));
    }

    #[test]
    fn a_step_scales_the_controllers_commands_for_the_fc() {
        let v = Vehicle::paper();
        let cfg = PilotConfig {
            control: ControlConfig::default(),
            estimator_time_constant: Some(0.2),
            governor: Some(GovernorConfig::default()),
        };
        let mut p = Pilot::new(&v, cfg).unwrap();
        let at = Vector3::new(0.0, 0.0, -1.0);
        // A hover at `at`: every control point there.
        let traj = Trajectory {
            segments: vec![crate::planner::trajectory::Segment {
                t0: 0.0,
                duration: 1.0,
                control: [vec![at.x; 8], vec![at.y; 8], vec![at.z; 8], vec![0.18; 8]],
            }],
            yaw: 0.0,
        };
        let est = p.observe(&hover(0.0, at));
        let s = p.step(&est, &traj, 0.0);
        assert!(s.clock.is_on_time());
        let sc = ActuatorScaling::new(&v);
        for (c, w) in s.actuators.motors.iter().zip(s.output.motor_speed) {
            assert_eq!(*c, sc.motor_to_control(w));
        }
        // Hovering at rest on its reference: four like commands within range.
        let m = s.actuators.motors;
        assert!(m.iter().all(|c| c.abs() < 1.0), "{m:?}");
        let spread =
            m.iter().fold(f32::MIN, |a, b| a.max(*b)) - m.iter().fold(f32::MAX, |a, b| a.min(*b));
        assert!(spread < 0.05, "{m:?}");
    }
}
