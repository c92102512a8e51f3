//! One control period of the core, on each FC ATTITUDE: the controller
//! steps on the estimate against the reference, and its commands go to
//! the FC (motor speeds and servo in Direct mode, an attitude and thrust
//! target in Attitude mode). Always answers, so a lockstep SITL moves on.

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavSeverity, ATTITUDE_DATA, SET_ACTUATOR_CONTROL_TARGET_DATA,
    SET_ATTITUDE_TARGET_DATA,
};

use super::*;
use crate::control::{ControlConfig, Estimate};

impl Core {
    pub(super) fn build_controller(&mut self) -> Result<(), ControlError> {
        let mode = if self.param("MPC_MODE") >= 1.0 {
            OutputMode::Attitude
        } else {
            OutputMode::Direct
        };
        let cfg = ControlConfig {
            position_rate_hz: self.param("MPC_POS_HZ") as f64,
            attitude_rate_hz: self.param("MPC_ATT_HZ") as f64,
            ny: self.param("MPC_NY") as usize,
            nu: self.param("MPC_NU") as usize,
            mode,
            ..ControlConfig::default()
        };
        self.controller = Some(Controller::new(&self.vehicle, cfg)?);
        self.output_mode = mode;
        Ok(())
    }

    /// One control period, on each FC ATTITUDE. Always answers (a setpoint
    /// or a lockstep tick) so a lockstep SITL keeps moving.
    pub(super) fn control_step(&mut self, a: &ATTITUDE_DATA) {
        let t = a.time_boot_ms as f64 / 1000.0;
        let est = self.estimate(a);
        let flying = self.mode.flying();
        if let (true, Some(est), Some(r), Some(ctl)) = (
            flying,
            est,
            self.reference.clone(),
            self.controller.as_mut(),
        ) {
            let tr = t - r.offset;
            // The controller works in the reference's time base.
            let est = Estimate { t: tr, ..est };
            let out = ctl.step(&est, &r.traj, tr);
            let d = |k| {
                let v = r.traj.eval(tr, k);
                Vector3::new(v[0], v[1], v[2])
            };
            self.target = Some(RefSample {
                t,
                pos: d(0),
                vel: d(1),
                acc: d(2),
                arm: r.traj.arm(tr),
            });
            if self.flight_log {
                let (p, v) = (d(0), d(1));
                let row = flight_log::StepRecord {
                    t,
                    t_plan: tr,
                    mode: self.mode as u32,
                    leg: self
                        .active
                        .as_ref()
                        .filter(|_| self.mode == FlightMode::Mission)
                        .map(|p| p.first_leg + self.next_leg),
                    reference: ([p.x, p.y, p.z], [v.x, v.y, v.z], r.traj.arm(tr)),
                    estimate: est,
                    output: out,
                };
                self.out.push(Effect::Log(Box::new(row)));
            }
            self.send_servo(a.time_boot_ms, out.servo_angle);
            match self.output_mode {
                OutputMode::Direct => {
                    let mut controls = [0f32; 8];
                    for (c, w) in controls.iter_mut().zip(out.motor_speed) {
                        *c = self.scaling.motor_to_control(w);
                    }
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
                        thrust: self.scaling.thrust_to_normalized(out.thrust),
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
        controls[0] = self.scaling.servo_to_control(angle);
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
