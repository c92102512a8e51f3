//! The dual-loop controller: its state, construction, and the step that
//! runs the position loop, the attitude loop, the allocation and the arm.

use super::attitude::{attitude_input_matrix, attitude_model, vee_log};
use super::median::MedianFilter;
use super::mpc::AugmentedMpc;
use super::position::{fc_rate_gains, position_model};
use super::{
    ControlConfig, ControlError, ControlOutput, DisturbanceObserver, Estimate, LoopDiagnostics,
    ObserverConfig, ObserverModel, OutputMode, PlanClock, StepDiagnostics,
};
use crate::planner::trajectory::Trajectory;
use morphlink_vehicle::{frames, ArmServo, Vehicle};
use nalgebra::{DMatrix, UnitQuaternion, Vector3, Vector4};

/// Which loop's QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loop {
    Position,
    Attitude,
}

/// The dual-loop controller.
#[derive(Debug, Clone)]
pub struct Controller {
    pub(super) vehicle: Vehicle,
    pub(super) cfg: ControlConfig,
    pub(super) servo: ArmServo,
    pub(super) steps_per_position: usize,
    pub(super) dt_att: f64,
    pub(super) dt_pos: f64,
    pub(super) pos_mpc: AugmentedMpc,
    /// With `fc_loop`: the position MPC at each grid arm length
    /// (`POSITION_SCHEDULE` points over the arm's range), the one in use
    /// taken out into `pos_mpc`; empty otherwise.
    pub(super) pos_schedule: Vec<Option<AugmentedMpc>>,
    pub(super) pos_active: usize,
    pub(super) att_mpc: AugmentedMpc,
    pub(super) calls: u64,
    // Position loop memory.
    pub(super) pos_x_prev: Option<Vec<f64>>,
    /// The lag state s of the position model (and, with `fc_loop`, the
    /// tilt rates ṡ_φ, ṡ_θ after it), advanced with the corrections applied
    /// (an open-loop actuator model, no noisy differencing).
    pub(super) pos_lag_state: Vec<f64>,
    pub(super) pos_lag_decay: [f64; 3],
    pub(super) pos_correction: [f64; 3],
    pub(super) pos_applied: [f64; 3],
    pub(super) pos_diag: LoopDiagnostics,
    pub(super) pos_solve_time: f64,
    // Attitude loop memory.
    pub(super) att_x_prev: Option<[f64; 9]>,
    /// Achieved angular acceleration of the attitude model's lag state.
    pub(super) att_lag_state: [f64; 3],
    pub(super) att_correction: [f64; 3],
    pub(super) att_applied: [f64; 3],
    pub(super) att_solve_time: f64,
    pub(super) servo_prev: Option<f64>,
    pub(super) pos_filter: Option<MedianFilter<3>>,
    pub(super) att_filter: Option<MedianFilter<3>>,
    pub(super) fallbacks: [u64; 2],
    pub(super) last_output: Option<ControlOutput>,
    /// `feedforward_lead_s` resolved for the mode: roll/pitch, thrust.
    pub(super) ff_lead: [f64; 2],
    /// `measured_lag_state` resolved for the mode.
    pub(super) measured_lag: bool,
    /// `position_error_max` scaled to the position horizon (see there).
    pub(super) pos_error_max: Option<f64>,
    /// `fc_loop` resolved for the mode (`None` in Direct mode).
    pub(super) fc_loop: Option<[f64; 2]>,
    /// Plan clock of the current step (on time unless a governor scales it).
    pub(super) clock: PlanClock,
    pub(super) observer: Option<DisturbanceObserver>,
    /// The observer's roll, pitch, thrust compensation, held between
    /// position steps; part of the feed-forward.
    pub(super) pos_comp: [f64; 3],
    /// The thrust headroom in force (`thrust_headroom_tracking` … `thrust_headroom`).
    pub(super) headroom: f64,
    /// Direct mode with `position_thrust_axis`: the position model's
    /// continuous (A, B) at hover, whose thrust column `position_step`
    /// turns onto the plan's thrust axis every step; `None` otherwise (the
    /// model stays hover's).
    pub(super) pos_model: Option<(DMatrix<f64>, DMatrix<f64>)>,
}

/// Grid points of the position model's arm-length schedule (Attitude mode
/// with `fc_loop`): 1 cm apart over the paper's 0.11–0.18 m, so the FC's
/// effective rate gain (∝ 1/I(l)) differs by under 9 % from the grid's.
pub const POSITION_SCHEDULE: usize = 8;

/// x = [e; ė] ⇒ x_a = [x(k) − x(k−1); e(k)] (seed eq. 27).
///
/// The differences are taken on the measurements as they are. Summed over
/// the steps, the velocity form's law `Δu = −K_Δx·Δx − K_y·y` is the state
/// feedback `u = −K_Δx·x − K_y·Σy`, so measurement noise reaches `u` only
/// through the proportional gain (it is amplified in Δu, not in u). A
/// smoothed Δe (e.g. from the rates) would instead hide position jumps from
/// the proportional path and leave only the integral to recover them.
pub(super) fn augmented_state<const N: usize, const NA: usize>(
    x: &[f64; N],
    prev: &[f64; N],
) -> [f64; NA] {
    let mut xa = [0.0; NA];
    for i in 0..N {
        xa[i] = x[i] - prev[i];
    }
    xa[N..N + 3].copy_from_slice(&x[..3]);
    xa
}

impl Controller {
    /// Build both loops for `vehicle`.
    pub fn new(vehicle: &Vehicle, cfg: ControlConfig) -> Result<Self, ControlError> {
        let k = cfg.validate()?;
        let dt_att = 1.0 / cfg.attitude_rate_hz;
        let dt_pos = k as f64 * dt_att;
        let lag = cfg.attitude_lag_s.unwrap_or(match cfg.mode {
            OutputMode::Direct => [0.04, 0.02],
            OutputMode::Attitude => [0.17, 0.02],
        });
        let ff_lead = cfg.feedforward_lead_s.unwrap_or(match cfg.mode {
            OutputMode::Direct => [0.0, 0.0],
            OutputMode::Attitude => lag,
        });
        let fc_loop = match cfg.mode {
            OutputMode::Direct => None,
            OutputMode::Attitude => cfg.fc_loop,
        };
        let measured_lag = cfg
            .measured_lag_state
            .unwrap_or(cfg.mode == OutputMode::Attitude);
        let pos_ny = cfg.position_ny.unwrap_or(match cfg.mode {
            OutputMode::Direct => cfg.ny,
            OutputMode::Attitude => 40,
        });
        let position_mpc = |l: f64| {
            let (pa, pb, pc) =
                position_model(vehicle, lag, fc_loop.map(|g| fc_rate_gains(vehicle, g, l)));
            AugmentedMpc::new(
                pa,
                &pb,
                pc,
                dt_pos,
                pos_ny,
                cfg.nu,
                &cfg.position_weights.output,
                &cfg.position_weights.moves,
            )
        };
        let mut pos_schedule = Vec::new();
        let mut pos_active = 0;
        let (lo, hi) = (vehicle.arm.min, vehicle.arm.max);
        if fc_loop.is_some() && hi > lo {
            for i in 0..POSITION_SCHEDULE {
                let l = lo + (hi - lo) * i as f64 / (POSITION_SCHEDULE - 1) as f64;
                pos_schedule.push(Some(position_mpc(l)?));
            }
            // Start at the nominal arm's grid point.
            let f = (vehicle.arm.nominal - lo) / (hi - lo) * (POSITION_SCHEDULE - 1) as f64;
            pos_active = (f.round().max(0.0) as usize).min(POSITION_SCHEDULE - 1);
        }
        let pos_model = (cfg.mode == OutputMode::Direct && cfg.position_thrust_axis).then(|| {
            let (a, b, _) = position_model(vehicle, lag, None);
            (a, b)
        });
        let pos_mpc = match pos_schedule.get_mut(pos_active).and_then(Option::take) {
            Some(m) => m,
            None => position_mpc(vehicle.arm.nominal)?,
        };
        let (a, c) = attitude_model(vehicle.motor.time_constant);
        // Roll and pitch over their horizon, yaw over its own (see `yaw_ny`).
        let att_ny = cfg.attitude_ny.unwrap_or(cfg.ny);
        let yaw_ny = cfg.yaw_ny.unwrap_or(att_ny);
        let att_mpc = AugmentedMpc::new(
            a,
            &attitude_input_matrix(vehicle, vehicle.arm.nominal),
            c,
            dt_att,
            att_ny.max(yaw_ny),
            cfg.nu,
            &cfg.attitude_weights.output,
            &cfg.attitude_weights.moves,
        )?
        .with_output_horizons(&[att_ny, att_ny, yaw_ny])?;
        let filt = cfg.median_filter.map(MedianFilter::<3>::new);
        Ok(Self {
            vehicle: vehicle.clone(),
            servo: ArmServo::new(vehicle),
            steps_per_position: k,
            dt_att,
            dt_pos,
            pos_mpc,
            pos_schedule,
            pos_active,
            att_mpc,
            calls: 0,
            pos_x_prev: None,
            pos_lag_state: vec![0.0; if fc_loop.is_some() { 5 } else { 3 }],
            pos_lag_decay: [
                (-dt_pos / lag[0]).exp(),
                (-dt_pos / lag[0]).exp(),
                (-dt_pos / lag[1]).exp(),
            ],
            pos_correction: [0.0; 3],
            pos_applied: [0.0; 3],
            pos_diag: LoopDiagnostics::empty(),
            pos_solve_time: 0.0,
            att_x_prev: None,
            att_lag_state: [0.0; 3],
            att_correction: [0.0; 3],
            att_applied: [0.0; 3],
            att_solve_time: 0.0,
            servo_prev: None,
            pos_filter: filt.clone(),
            att_filter: filt,
            fallbacks: [0; 2],
            last_output: None,
            ff_lead,
            measured_lag,
            pos_error_max: cfg.position_error_max.map(|m| {
                if pos_ny == cfg.ny {
                    m
                } else {
                    m * pos_ny as f64 / cfg.ny as f64
                }
            }),
            fc_loop,
            clock: PlanClock::on_time(0.0),
            observer: cfg.disturbance_observer.map(|o| {
                let model = o.model.unwrap_or(match cfg.mode {
                    OutputMode::Direct => ObserverModel::Plan,
                    OutputMode::Attitude => ObserverModel::SmallAngle,
                });
                let o = ObserverConfig {
                    model: Some(model),
                    ..o
                };
                DisturbanceObserver::new(o, vehicle.body.mass, vehicle.body.gravity, lag[1])
            }),
            pos_comp: [0.0; 3],
            headroom: cfg.thrust_headroom,
            pos_model,
            cfg,
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }

    /// Seconds between attitude steps (the rate `step` must be called at).
    pub fn attitude_period(&self) -> f64 {
        self.dt_att
    }

    /// Seconds between position steps.
    pub fn position_period(&self) -> f64 {
        self.dt_pos
    }

    /// QPs that failed and fell back to the saturated unconstrained move,
    /// `(position, attitude)`.
    pub fn fallback_count(&self) -> (u64, u64) {
        (self.fallbacks[0], self.fallbacks[1])
    }

    /// The loop's MPC (prediction matrices, last problem).
    pub fn mpc(&self, which: Loop) -> &AugmentedMpc {
        match which {
            Loop::Position => &self.pos_mpc,
            Loop::Attitude => &self.att_mpc,
        }
    }

    /// The last QP of a loop in the INTERFACES.md format (`--export-mpc-qp`);
    /// `None` before that loop has run.
    pub fn export_qp(&self, which: Loop) -> Option<crate::qp_json::QpJson> {
        match which {
            Loop::Position if self.pos_x_prev.is_some() => {
                Some(self.pos_mpc.last_qp_json(self.pos_solve_time))
            }
            Loop::Attitude if self.att_x_prev.is_some() => {
                Some(self.att_mpc.last_qp_json(self.att_solve_time))
            }
            _ => None,
        }
    }

    /// One controller step at time `t` (plan time base). Call at the attitude
    /// rate; the position loop runs on every `attitude_rate/position_rate`-th
    /// call, starting with the first.
    pub fn step(&mut self, est: &Estimate, reference: &Trajectory, t: f64) -> ControlOutput {
        self.step_governed(est, reference, &PlanClock::on_time(t))
    }

    /// [`Controller::step`] along the reference flown at a scaled plan
    /// clock (a [`ReferenceGovernor`](super::ReferenceGovernor)'s): the reference is p(τ(t)) and every
    /// feed-forward derivative follows the chain rule, so a slowed or held
    /// reference asks for the velocity and acceleration it really has.
    pub fn step_governed(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        clock: &PlanClock,
    ) -> ControlOutput {
        let t = clock.tau;
        if !est.is_finite() || !t.is_finite() || !clock.rate.is_finite() || !clock.accel.is_finite()
        {
            // Hold what was commanded last (or hover at the nominal arm).
            let mut out = self.last_output.unwrap_or_else(|| self.hover_output());
            out.diagnostics.bad_estimate = true;
            out.diagnostics.position_updated = false;
            self.fallbacks[0] += 1;
            self.last_output = Some(out);
            return out;
        }
        self.clock = *clock;
        let ff = self.feedforward(reference, t);
        let position_updated = self.calls % self.steps_per_position as u64 == 0;
        if position_updated {
            self.position_step(est, reference, t, &ff);
        }
        self.calls += 1;
        let (roll, pitch, yaw, thrust) = self.target(&ff);
        let r_target = frames::rotation_from_euler(roll, pitch, yaw);
        let r_est = est.attitude.to_rotation_matrix().into_inner();
        let attitude_error = vee_log(&(r_target.transpose() * r_est)).norm();
        let thrust = match self.cfg.mode {
            OutputMode::Direct => {
                let rate_error = (est.body_rate - ff.body_rate).norm();
                let t = self.attitude_priority_thrust(attitude_error, rate_error, thrust);
                self.torque_feasible_thrust(est, t)
            }
            OutputMode::Attitude => thrust,
        };
        let l = est.arm.clamp(self.vehicle.arm.min, self.vehicle.arm.max);
        let (torque, att_diag) = match self.cfg.mode {
            OutputMode::Direct => {
                let (tau, d) = self.attitude_step(est, reference, t, &ff, &r_target, thrust);
                (tau, Some(d))
            }
            OutputMode::Attitude => (ff.torque, None),
        };
        let alloc = self
            .vehicle
            .effectiveness(l)
            .allocate(&Vector4::new(thrust, torque.x, torque.y, torque.z));
        let (wmin, wmax) = self.vehicle.speed_range();
        let motor_speed: [f64; 4] = std::array::from_fn(|i| alloc.w2[i].sqrt().clamp(wmin, wmax));
        // Arm: the servo inverse of the plan's l, l̇, l̈, then the slew limit.
        let flat_arm = self.flat_at(reference, t).arm;
        let cmd = self
            .servo
            .command(flat_arm[0], flat_arm[1], flat_arm[2])
            .angle;
        let prev = self
            .servo_prev
            .unwrap_or_else(|| self.servo.static_angle(l));
        let servo_angle = self.servo.slew(prev, cmd, self.dt_att);
        self.servo_prev = Some(servo_angle);
        let out = ControlOutput {
            attitude_target: frames::quaternion_from_rotation(&r_target),
            thrust,
            torque,
            motor_speed,
            servo_angle,
            diagnostics: StepDiagnostics {
                position_updated,
                position: self.pos_diag,
                attitude: att_diag,
                feedforward_ok: ff.ok,
                reference_rpy: [ff.roll, ff.pitch, ff.yaw],
                target_rpy: [roll, pitch, yaw],
                attitude_error,
                allocation_clipped: alloc.thrust_clipped || alloc.tilt_clipped || alloc.yaw_clipped,
                bad_estimate: false,
            },
        };
        self.last_output = Some(out);
        out
    }

    pub(super) fn hover_output(&self) -> ControlOutput {
        let w = self.vehicle.hover_speed();
        ControlOutput {
            attitude_target: UnitQuaternion::identity(),
            thrust: self.vehicle.hover_thrust(),
            torque: Vector3::zeros(),
            motor_speed: [w; 4],
            servo_angle: self.servo.static_angle(self.vehicle.arm.nominal),
            diagnostics: StepDiagnostics {
                position_updated: false,
                position: self.pos_diag,
                attitude: None,
                feedforward_ok: false,
                reference_rpy: [0.0; 3],
                target_rpy: [0.0; 3],
                attitude_error: 0.0,
                allocation_clipped: false,
                bad_estimate: true,
            },
        }
    }
}
