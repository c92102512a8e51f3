//! One control period of the core, on each FC ATTITUDE: the controller
//! steps on the estimate against the reference, and its commands go to
//! the FC (motor speeds and servo in Direct mode, an attitude and thrust
//! target in Attitude mode). Always answers, so a lockstep SITL moves on.

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavSeverity, ATTITUDE_DATA, LOCAL_POSITION_NED_DATA,
    SET_ACTUATOR_CONTROL_TARGET_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::MessageData;

use super::*;
use crate::control::pilot::record::Phase;
use crate::control::pilot::PilotConfig;
use crate::control::{ControlConfig, GovernorConfig};
use crate::gcs::params::ParamProtocol;

impl Core {
    /// Build the pilot from the parameters (at arming: a running one is
    /// not rebuilt mid-flight); the estimate so far is kept.
    pub(super) fn build_pilot(&mut self) -> Result<(), PilotError> {
        let mut pilot = pilot_of(&self.vehicle, &self.params)?;
        pilot.keep_estimate(&self.pilot);
        self.pilot = pilot;
        self.output_mode = output_mode(&self.params);
        Ok(())
    }

    /// Ask the FC for LOCAL_POSITION_NED at the control rate (MPC_ATT_HZ),
    /// at each arming. The estimate between two of them runs on the last
    /// one's velocity: at an FC's usual 50 Hz that is up to 20 ms old, which
    /// under the plan's 4 m/s² put the paper mission 7–12 mm off its path
    /// through `serve` where `sim` (a fix every step) flies 0.6 mm.
    /// A refusal comes back as a warning to the ground stations.
    pub(super) fn request_position_stream(&mut self) {
        let interval_us = 1e6 / self.param("MPC_ATT_HZ").max(1.0);
        self.send_fc(&fc_command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            LOCAL_POSITION_NED_DATA::ID as f32,
            interval_us.round(),
        ));
    }

    /// The reference's time now (FC time less its offset and the
    /// governor's delay).
    pub(super) fn ref_time(&self, r: &Reference) -> f64 {
        let delay = self.pilot.governor().map_or(0.0, |g| g.delay());
        self.fc_time() - r.offset - delay
    }

    /// A new reference: the governor guards `entrances` (its time), on
    /// time from now.
    pub(super) fn set_entrances(&mut self, entrances: &[f64]) {
        if let Err(e) = self.pilot.set_entrances(entrances) {
            tracing::error!("governor: {e}");
        }
        self.gov_hold_since = None;
    }

    /// Move the governor's clock on by the FC time since the last step
    /// (none across a gap: the reference is renewed after one).
    fn advance_governor(&mut self, t: f64) {
        if let Some(dt) = self.last_step_t.map(|t0| t - t0) {
            if dt > 0.0 && dt <= 0.1 {
                self.pilot.advance(dt);
            }
        }
        self.last_step_t = Some(t);
    }

    /// A governor hold is bounded: off the plan for GOV_HOLD_MAX seconds
    /// before a corridor, the mission gives up to HOLD (braking from the
    /// state as it is) and says so.
    fn governor_gave_up(&mut self, t: f64) -> bool {
        let holding =
            self.mode == FlightMode::Mission && self.pilot.governor().is_some_and(|g| g.holding());
        if !holding {
            self.gov_hold_since = None;
            return false;
        }
        let since = *self.gov_hold_since.get_or_insert(t);
        let max = self.param("GOV_HOLD_MAX") as f64;
        if t - since <= max {
            return false;
        }
        self.text(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("Governor: off the plan {max:.1} s before a corridor, holding"),
        );
        self.starting = None;
        self.hold_here();
        true
    }

    /// One control period, on each FC ATTITUDE. Always answers (a setpoint
    /// or a lockstep tick) so a lockstep SITL keeps moving.
    pub(super) fn control_step(&mut self, a: &ATTITUDE_DATA) {
        let t = a.time_boot_ms as f64 / 1000.0;
        let est = self.estimate(a);
        let flying = self.mode.flying();
        if let (true, Some(est), Some(r)) = (flying, est, self.reference.clone()) {
            // The pilot works in the reference's time base; the governor
            // may hold its clock (τ = tr) behind FC time.
            let step = self.pilot.step(&est, &r.traj, t - r.offset);
            self.advance_governor(t);
            let (tr, est, out) = (step.clock.tau, step.estimate, step.output);
            let d = |k| {
                let v = r.traj.eval(tr, k);
                Vector3::new(v[0], v[1], v[2])
            };
            self.target = Some(RefSample {
                t,
                pos: d(0),
                vel: d(1) * step.clock.rate,
                acc: d(2),
                arm: r.traj.arm(tr),
            });
            if self.flight_log {
                let mut row = self.pilot.record(t, &step, &r.traj);
                row.phase = Some(Phase {
                    mode: self.mode as u32,
                    leg: self
                        .active
                        .as_ref()
                        .filter(|_| self.mode == FlightMode::Mission)
                        .map(|p| p.first_leg + self.next_leg),
                });
                self.out.push(Effect::Log(Box::new(row)));
            }
            self.send_servo(a.time_boot_ms, out.servo_angle);
            match self.output_mode {
                OutputMode::Direct => {
                    let mut controls = [0f32; 8];
                    controls[..4].copy_from_slice(&step.actuators.motors);
                    self.send_fc(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
                        SET_ACTUATOR_CONTROL_TARGET_DATA {
                            time_usec: a.time_boot_ms as u64 * 1000,
                            controls,
                            group_mlx: 0,
                            target_system: 1,
                            target_component: 1,
                        },
                    ));
                }
                OutputMode::Attitude => {
                    let q = out.attitude_target;
                    self.send_fc(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                        time_boot_ms: a.time_boot_ms,
                        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                        thrust: step.actuators.thrust,
                        target_system: 1,
                        target_component: 1,
                        type_mask: AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4),
                        ..Default::default()
                    }));
                }
            }
            // A vehicle far off its reference is not flying the plan:
            // land where it is rather than report progress it has not made.
            let err = (est.pos - d(0)).norm();
            if err > self.param("FS_TRACK_ERR") as f64 && self.mode != FlightMode::Land {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Failsafe: tracking error {err:.2} m, landing"),
                );
                self.land_from(est.pos);
                return;
            }
            if self.governor_gave_up(t) {
                return;
            }
            self.progress(t, tr, &r, &est);
        } else {
            if flying && est.is_none() && !self.fc.stale_reported {
                // No position: stop commanding motion; the FC's own
                // failsafe takes over if this lasts.
                self.fc.stale_reported = true;
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: FC position stale, not commanding",
                );
            }
            // In flight the arm stays as it is (a corridor may need it short).
            if !flying {
                let servo = self.servo.static_angle(self.vehicle.arm.nominal);
                self.send_servo(a.time_boot_ms, servo);
            }
            self.send_fc(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: a.time_boot_ms,
                q: [1.0, 0.0, 0.0, 0.0],
                target_system: 1,
                target_component: 1,
                type_mask: AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4 | 64 | 128),
                ..Default::default()
            }));
        }
    }

    fn send_servo(&mut self, t_ms: u32, angle: f64) {
        let mut controls = [0f32; 8];
        controls[0] = self.pilot.scaling().servo_to_control(angle);
        self.send_fc(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
            SET_ACTUATOR_CONTROL_TARGET_DATA {
                time_usec: t_ms as u64 * 1000,
                controls,
                group_mlx: 2,
                target_system: 1,
                target_component: 1,
            },
        ));
    }
}

/// The pilot the parameters ask for.
pub(super) fn pilot_of(vehicle: &Vehicle, params: &ParamProtocol) -> Result<Pilot, PilotError> {
    let p = |name: &str| params.get(name).unwrap_or(0.0);
    let control = ControlConfig {
        position_rate_hz: p("MPC_POS_HZ") as f64,
        attitude_rate_hz: p("MPC_ATT_HZ") as f64,
        ny: p("MPC_NY") as usize,
        nu: p("MPC_NU") as usize,
        mode: output_mode(params),
        ..ControlConfig::default()
    };
    let tau = p("EST_TAU") as f64;
    let cfg = PilotConfig {
        control,
        // EST_TAU 0: the FC's state as it comes.
        estimator_time_constant: (tau > 0.0).then_some(tau),
        // The reference governor of `morphlink sim`, at its defaults.
        governor: (p("GOV_ENABLE") >= 1.0).then(GovernorConfig::default),
    };
    Pilot::new(vehicle, cfg)
}

fn output_mode(params: &ParamProtocol) -> OutputMode {
    if params.get("MPC_MODE").unwrap_or(0.0) >= 1.0 {
        OutputMode::Attitude
    } else {
        OutputMode::Direct
    }
}
