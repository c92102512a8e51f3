//! The position loop (seed eq. 19): its model, its bounds on the totals,
//! the disturbance observer's compensation, and the attitude target it
//! hands the attitude loop.

use super::feedforward::Feedforward;
use super::mpc::MoveBounds;
use super::observer::thrust_jacobian;
use super::qp::QpStatus;
use super::{Controller, DisturbanceObserver, Estimate, LoopDiagnostics};
use crate::planner::trajectory::Trajectory;
use morphlink_vehicle::{frames, Vehicle};
use nalgebra::{DMatrix, Rotation3, Vector3};
use std::time::Instant;

/// The position loop's model: per axis a double integrator driven through
/// the response of the achieved correction to the commanded one. State:
/// error (fwd, right, down), its rate, and the achieved corrections
/// s = (δφ, δθ, δT); inputs: the commanded corrections. `ë_fwd = −g·s_θ`,
/// `ë_right = g·s_φ`, `ë_down = −s_T/m`, and for the thrust (and, without
/// `fc_loop`, for the tilt) a first-order lag `ṡ = (δu − s)/τ`.
///
/// With `fc_loop = Some([[k_a, k_r]; 2])` (Attitude mode: an FC's cascaded
/// attitude-P / rate-P loop, PX4's structure, roll and pitch) the tilt
/// follows that loop's closed loop instead, `s̈ = k_a·k_r·(δu − s) − k_r·ṡ`
/// (k_r as the airframe really gets it: [`fc_rate_gains`]), and the state
/// gains the tilt rates (ṡ_φ, ṡ_θ) at indices 9 and 10 (11 states). Its
/// low-frequency lag is the first-order model's, `k_r/(k_a·k_r) = 1/k_a`;
/// what differs is the phase above ~1 Hz, where the position loop's
/// gain on the measured tilt closes a loop through the FC (see
/// `ControlConfig::fc_loop`).
pub(super) fn position_model(
    v: &Vehicle,
    lag: [f64; 2],
    fc_loop: Option<[[f64; 2]; 2]>,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let g = v.body.gravity;
    let n = if fc_loop.is_some() { 11 } else { 9 };
    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, 3);
    let mut c = DMatrix::zeros(3, n);
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        c[(i, i)] = 1.0;
    }
    a[(4, 6)] = g; // roll right → accelerate right
    a[(3, 7)] = -g; // pitch nose up → accelerate backward
    a[(5, 8)] = -1.0 / v.body.mass; // more thrust → accelerate up (−down)
    let tau = [lag[0], lag[0], lag[1]];
    for j in 0..3 {
        if j < 2 {
            if let Some(gains) = fc_loop {
                let [ka, kr] = gains[j];
                // s_j' = ṡ_j (state 9 + j), ṡ_j' = ka·kr·(δu_j − s_j) − kr·ṡ_j.
                a[(6 + j, 9 + j)] = 1.0;
                a[(9 + j, 6 + j)] = -ka * kr;
                a[(9 + j, 9 + j)] = -kr;
                b[(9 + j, j)] = ka * kr;
                continue;
            }
        }
        a[(6 + j, 6 + j)] = -1.0 / tau[j];
        b[(6 + j, j)] = 1.0 / tau[j];
    }
    (a, b, c)
}

/// The FC loop `[k_a, k_r]` per tilt axis (roll, pitch) as the vehicle
/// gets it at arm length `l`. The FC is not morph-aware: it turns its
/// rate loop's angular-acceleration demand into torque with the inertia of
/// the nominal arm, so at arm `l` the achieved acceleration, and with it
/// the effective rate gain, is `k_r·I(l_nominal)/I(l)` (×1.65 at the paper's
/// 0.11 m). The service knows `l`; the position model follows it.
pub(super) fn fc_rate_gains(v: &Vehicle, fc: [f64; 2], l: f64) -> [[f64; 2]; 2] {
    let i_fc = v.inertia_diag(v.arm.nominal);
    let i = v.inertia_diag(l);
    [[fc[0], fc[1] * i_fc.x / i.x], [fc[0], fc[1] * i_fc.y / i.y]]
}

/// The Euler roll and pitch rates of a body turning at `body_rate` at
/// attitude `(roll, pitch)` (ZYX).
pub(super) fn tilt_rates(roll: f64, pitch: f64, body_rate: &Vector3<f64>) -> [f64; 2] {
    let (sr, cr) = roll.sin_cos();
    let tp = pitch.tan();
    [
        body_rate.x + (body_rate.y * sr + body_rate.z * cr) * tp,
        body_rate.y * cr - body_rate.z * sr,
    ]
}

/// `e` with its horizontal part (x, y) scaled to norm ≤ `max` and its z
/// clamped to ±`max`.
pub(super) fn clamp_error(e: &Vector3<f64>, max: f64) -> Vector3<f64> {
    let h = e.x.hypot(e.y);
    let k = if h > max { max / h } else { 1.0 };
    Vector3::new(e.x * k, e.y * k, e.z.clamp(-max, max))
}

impl Controller {
    /// The tilt at which the thrust bound in force still carries the
    /// weight (as the observer sees it). Never below a fifth of `tilt_max`.
    ///
    /// Not the top of the band attitude priority leaves (it was, from
    /// before the error clamp `position_error_max`, when a large sideways
    /// burst at 3 s tilted on while the band held the thrust and sank into
    /// the ground): the band lasts only while the attitude is off its
    /// target, and its 17.6 N carries the weight only up to ≈ 0.4 rad, as
    /// far as the plan itself pitches at 3–4 s. The bound then left no tilt
    /// to brake with: 0.4 and 0.5 m sideways bursts at 3 s overshot by
    /// 0.26 m and settled 0 of 20 within 3 s (3.44 / 3.32 s), and 20 of 20
    /// with the thrust bound's tilt (2.70 / 2.28 s, 0 ground contacts in
    /// the Direct sweep; docs/reliability.md).
    pub(super) fn tilt_limit(&self) -> f64 {
        let tilt_max = self.vehicle.limits.tilt_max;
        let top = self.thrust_bounds().1;
        let weight = self.vehicle.weight() + self.pos_comp[2].max(0.0);
        let c = (weight / top).clamp(0.0, 1.0);
        c.acos().clamp(0.2 * tilt_max, tilt_max)
    }

    pub(super) fn position_limits(&self) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let l = &self.vehicle.limits;
        let tilt = self.tilt_limit();
        let (tmin, tmax) = self.thrust_bounds();
        let mut dtilt = l.tilt_step_fraction * l.tilt_max;
        if let Some(r) = self.cfg.tilt_rate_max {
            dtilt = dtilt.min(r * self.dt_pos);
        }
        let dthrust = l.thrust_step_fraction_mg * self.vehicle.weight();
        // A tilt bound that shrank below what is flown closes in at the
        // move bound, so the QP stays feasible.
        let t: [f64; 2] = std::array::from_fn(|r| tilt.max(self.pos_applied[r].abs() - dtilt));
        (
            [-t[0], -t[1], tmin],
            [t[0], t[1], tmax],
            [dtilt, dtilt, dthrust],
        )
    }

    /// Run the position loop at time `t`.
    pub(super) fn position_step(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        t: f64,
        ff0: &Feedforward,
    ) {
        let nu = self.cfg.nu;
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), ff0.yaw);
        let e_true = rz.inverse() * (est.pos - ff0.pos);
        let e = match self.pos_error_max {
            Some(m) => clamp_error(&e_true, m),
            None => e_true,
        };
        let ed = rz.inverse() * (est.vel - ff0.vel);
        let first = self.pos_x_prev.is_none();
        self.headroom = match self.cfg.thrust_headroom_tracking {
            Some(h) => {
                let w = ((e_true.norm() - 0.05) / 0.15).clamp(0.0, 1.0);
                h + (self.cfg.thrust_headroom - h) * w
            }
            None => self.cfg.thrust_headroom,
        };
        self.pos_comp = self.observe(est, reference, t, ff0);
        let comp = self.pos_comp;
        let ffu = |f: &Feedforward| [f.roll + comp[0], f.pitch + comp[1], f.thrust + comp[2]];
        self.schedule_position_model(est.arm);
        let nl = self.pos_lag_state.len();
        if first {
            // Start as if the feed-forward had been flying: no correction yet.
            self.pos_applied = ffu(ff0);
            self.pos_correction = [0.0; 3];
            self.pos_lag_state = vec![0.0; nl];
        } else if self.fc_loop.is_some() {
            // s(k) (and ṡ) from the model's own exact ZOH rows.
            let (ad, bd) = (self.pos_mpc.a_d(), self.pos_mpc.b_d());
            let next: Vec<f64> = (0..nl)
                .map(|r| {
                    let row = 6 + r;
                    (0..nl)
                        .map(|m| ad[(row, 6 + m)] * self.pos_lag_state[m])
                        .sum::<f64>()
                        + (0..3)
                            .map(|i| bd[(row, i)] * self.pos_correction[i])
                            .sum::<f64>()
                })
                .collect();
            self.pos_lag_state = next;
        } else {
            // s(k) from s(k−1) and the correction held since (exact ZOH).
            for j in 0..3 {
                let a = self.pos_lag_decay[j];
                self.pos_lag_state[j] =
                    a * self.pos_lag_state[j] + (1.0 - a) * self.pos_correction[j];
            }
        }
        let mut sl = self.pos_lag_state.clone();
        if self.measured_lag {
            // The model's achieved tilt is relative to the plan's attitude
            // now (not the lead sampled one).
            let now = self.feedforward_at(reference, t);
            let r = est.attitude.to_rotation_matrix().into_inner();
            let (roll, pitch, _) = frames::euler_from_rotation(&r);
            sl[0] = frames::wrap_pi(roll - now.roll - comp[0]);
            sl[1] = frames::wrap_pi(pitch - now.pitch - comp[1]);
            if nl == 5 {
                // And its rate: the measured tilt rates less the plan's
                // (the observer's compensation moves slowly).
                let flown = tilt_rates(roll, pitch, &est.body_rate);
                let plan = tilt_rates(now.roll, now.pitch, &now.body_rate);
                sl[3] = flown[0] - plan[0];
                sl[4] = flown[1] - plan[1];
            }
        }
        let mut x = vec![e.x, e.y, e.z, ed.x, ed.y, ed.z];
        x.extend_from_slice(&sl);
        let mut prev = self.pos_x_prev.clone().unwrap_or_else(|| x.clone());
        if let Some(jump) = self.cfg.position_jump_m {
            self.explain_jumps(&x, &mut prev, jump);
        }
        let mut xa: Vec<f64> = x.iter().zip(&prev).map(|(a, b)| a - b).collect();
        xa.extend_from_slice(&x[..3]);
        let (lo, hi, dmax) = self.position_limits();
        // The feed-forward the correction is added to, one per move; its own
        // change eats into the move bounds.
        let prev_ff: [f64; 3] =
            std::array::from_fn(|r| self.pos_applied[r] - self.pos_correction[r]);
        let inputs = (0..nu).map(|i| {
            if i == 0 {
                ffu(ff0)
            } else {
                ffu(&self.feedforward(reference, t + i as f64 * self.dt_pos))
            }
        });
        let bounds = MoveBounds::around_feedforward(lo, hi, dmax, prev_ff, inputs);
        let mut rebuild_ok = true;
        if let Some((a0, b)) = &self.pos_model {
            // The thrust correction acts along the plan's thrust axis (the
            // observer's Jacobian's thrust column), not straight down: see
            // `ControlConfig::position_thrust_axis`.
            let j = thrust_jacobian(
                self.vehicle.body.mass,
                self.vehicle.body.gravity,
                [ff0.roll, ff0.pitch, ff0.thrust],
            );
            let mut a = a0.clone();
            a.view_mut((3, 8), (3, 1)).copy_from(&j.column(2));
            rebuild_ok = self.pos_mpc.set_model(a, b).is_ok();
        }
        let start = Instant::now();
        let mut step = self.pos_mpc.solve(&xa, None, &self.pos_correction, &bounds);
        if !rebuild_ok {
            step.fallback = true;
            step.status = QpStatus::NumericalError;
        }
        let solve_time = start.elapsed().as_secs_f64();
        if step.fallback {
            self.fallbacks[0] += 1;
        }
        let u_ff = ffu(ff0);
        let mut u: [f64; 3] =
            std::array::from_fn(|r| u_ff[r] + self.pos_correction[r] + step.du[r]);
        if let Some(f) = self.pos_filter.as_mut() {
            u = f.apply(u);
        }
        // What is applied respects the bounds on the totals, whatever the
        // filter or a fallback produced (the physical bound wins).
        self.pos_diag = LoopDiagnostics::bound_move(
            &mut u,
            &self.pos_applied,
            (lo, hi, dmax),
            first,
            &step,
            solve_time,
        );
        self.pos_solve_time = solve_time;
        self.pos_applied = u;
        self.pos_correction = std::array::from_fn(|r| u[r] - u_ff[r]);
        self.pos_x_prev = Some(x);
    }

    /// With the FC's loop in the model, fly the position MPC built at the
    /// grid arm length nearest `arm` (the schedule is built once: the
    /// model's A changes with l, so it is not an input-matrix rebuild).
    fn schedule_position_model(&mut self, arm: f64) {
        let n = self.pos_schedule.len();
        if n < 2 {
            return;
        }
        let (lo, hi) = (self.vehicle.arm.min, self.vehicle.arm.max);
        let f = ((arm.clamp(lo, hi) - lo) / (hi - lo) * (n - 1) as f64).round();
        let i = (f as usize).min(n - 1);
        if i == self.pos_active {
            return;
        }
        if let Some(next) = self.pos_schedule[i].take() {
            let old = std::mem::replace(&mut self.pos_mpc, next);
            self.pos_schedule[self.pos_active] = Some(old);
            self.pos_active = i;
        }
    }

    /// Take out of the position increments what the velocity does not
    /// explain, when it is more than `jump` in a step (horizontal norm and
    /// vertical apart): the velocity-form MPC reads `e(k) − e(k−1)` as the
    /// velocity, and a position jump (a burst, an estimator reset, or the
    /// complementary filter pulling the estimate a tenth of a jump's way
    /// every step after it) would be a phantom velocity of metres per
    /// second that it brakes with full tilt, building the real speed that
    /// then swings through the plan. The error itself (the output) keeps
    /// the jump, so the loop still closes it (through its integral, and at
    /// the bounded rate `position_error_max` leaves). Noise moves the
    /// estimate by well under a millimetre a step.
    fn explain_jumps(&self, x: &[f64], prev: &mut [f64], jump: f64) {
        let moved: [f64; 3] =
            std::array::from_fn(|i| x[i] - prev[i] - 0.5 * self.dt_pos * (x[3 + i] + prev[3 + i]));
        if moved[0].hypot(moved[1]) > jump {
            prev[0] += moved[0];
            prev[1] += moved[1];
        }
        if moved[2].abs() > jump {
            prev[2] += moved[2];
        }
    }

    /// Attitude target at this instant: feed-forward plus the held correction,
    /// tilt clamped to the bound.
    pub(super) fn target(&self, ff: &Feedforward) -> (f64, f64, f64, f64) {
        let tilt = self.vehicle.limits.tilt_max;
        let (tmin, tmax) = self.thrust_bounds();
        let c: [f64; 3] = std::array::from_fn(|k| self.pos_correction[k] + self.pos_comp[k]);
        (
            (ff.roll + c[0]).clamp(-tilt, tilt),
            (ff.pitch + c[1]).clamp(-tilt, tilt),
            ff.yaw,
            (ff.thrust + c[2]).clamp(tmin, tmax),
        )
    }

    /// Advance the disturbance observer over the last position period with
    /// the thrust really commanded then; its compensation at heading `yaw`
    /// (zero without an observer).
    pub(super) fn observe(
        &mut self,
        est: &Estimate,
        reference: &Trajectory,
        t: f64,
        ff0: &Feedforward,
    ) -> [f64; 3] {
        if self.observer.is_none() {
            return [0.0; 3];
        }
        let thrust = self
            .last_output
            .map_or_else(|| self.vehicle.hover_thrust(), |o| o.thrust);
        // Flown relative to the plan now (not the lead-sampled one).
        let now = self.feedforward_at(reference, t);
        let r = est.attitude.to_rotation_matrix().into_inner();
        let (roll, pitch, _) = frames::euler_from_rotation(&r);
        let flown = [
            frames::wrap_pi(roll - now.roll),
            frames::wrap_pi(pitch - now.pitch),
            thrust - now.thrust,
        ];
        let dt = self.dt_pos;
        let o = self.observer.as_mut().expect("checked above");
        o.update(
            dt,
            &(est.vel - ff0.vel),
            flown,
            [now.roll, now.pitch, now.thrust],
            ff0.yaw,
        );
        o.compensation([ff0.roll, ff0.pitch, ff0.thrust], ff0.yaw)
    }

    /// The position disturbance observer's estimate, NED m/s² (`None`
    /// without one).
    pub fn disturbance_estimate(&self) -> Option<Vector3<f64>> {
        self.observer.as_ref().map(DisturbanceObserver::estimate)
    }
}
