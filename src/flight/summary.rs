//! What a flight achieved, measured on the TRUE state: tracking errors,
//! attitude errors, bound violations, QP timing, corridor clearance,
//! recovery after a burst, and the failures the outcome monitor saw.

use morphlink_vehicle::frames;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::outcome::{self, Failure, OutcomeMonitor};
use super::{CorridorLeg, FlightConfig, StepRecord};
use crate::control::OutputMode;

/// Count and worst size of bound violations.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Violations {
    pub count: usize,
    pub worst: f64,
}

impl Violations {
    pub fn add(&mut self, v: f64) {
        if v > 1e-9 {
            self.count += 1;
            self.worst = self.worst.max(v);
        }
    }
}

/// Median, 99th percentile and maximum, s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Timing {
    pub median_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl Timing {
    pub fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Self {
            median_s: at(0.5),
            p99_s: at(0.99),
            max_s: *v.last().unwrap_or(&0.0),
        }
    }
}

/// What a flight achieved (all on the TRUE state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightSummary {
    pub mode: OutputMode,
    pub duration_s: f64,
    pub max_xy_error_m: f64,
    pub rms_xy_error_m: f64,
    pub max_z_error_m: f64,
    pub rms_z_error_m: f64,
    /// Largest |roll|, |pitch| or |yaw| difference between the true attitude
    /// and the attitude target flown. With the seed's one-sided noise
    /// (mean 0.005 rad) this includes that bias: the controller can only
    /// null the attitude it measures.
    pub max_attitude_error_rad: f64,
    /// The same outside the disturbance's recovery window (if any).
    pub max_attitude_error_undisturbed_rad: f64,
    /// The same on the REPORTED attitude (true + measurement noise) instead
    /// of the true one: the seed's simulation has one state, noise
    /// included, which its controller feeds back and its Fig. 7a plots.
    pub max_attitude_error_reported_rad: f64,
    pub u_violations: Violations,
    pub du_violations: Violations,
    pub qp_position: Timing,
    pub qp_attitude: Timing,
    pub fallbacks: u64,
    /// min over corridor legs of D − max-axis |lateral offset| − l (true state).
    pub min_clearance_m: Option<f64>,
    /// Time from the disturbance until the position error (3-D) stays below
    /// 0.02 m (`None` without a disturbance, or when the vehicle was lost).
    pub disturbance_recovery_s: Option<f64>,
    /// Largest xy error outside the first 0.5 s after the disturbance.
    pub max_xy_error_undisturbed_m: f64,
    /// The plan was flown to its end (the governor's holds fit into
    /// `max_delay_s`).
    pub completed: bool,
    /// Flight seconds the governor added to the plan (0: flown on time).
    pub plan_delay_s: f64,
    /// Largest tilt of the true attitude, rad.
    pub max_tilt_rad: f64,
    /// What went wrong (empty: nothing): a tumble, a ground contact (the
    /// flight stops there), a wall strike, a plan not flown to its end.
    pub failures: Vec<Failure>,
    pub wall_time_s: f64,
    /// Simulated seconds per wall-clock second.
    pub real_time_factor: f64,
}

impl FlightSummary {
    /// Any failure: the flight did not do what it was asked safely.
    pub fn failed(&self) -> bool {
        !self.failures.is_empty()
    }
}

/// Lateral offset of `p` from the segment's line, per-axis max.
fn lateral_offset(leg: &CorridorLeg, p: &Vector3<f64>) -> f64 {
    let d = leg.to - leg.from;
    let rel = p - leg.from;
    let n = d.norm();
    let off = if n > 1e-12 {
        let u = d / n;
        rel - u * rel.dot(&u)
    } else {
        rel
    };
    off.amax()
}

#[allow(clippy::too_many_arguments)]
pub(super) fn summarize(
    rows: &[StepRecord],
    cfg: &FlightConfig,
    mode: OutputMode,
    fallbacks: (u64, u64),
    t0: f64,
    disturbance_t: Option<f64>,
    wall_time: f64,
    monitor: &mut OutcomeMonitor,
) -> FlightSummary {
    let mut s = FlightSummary {
        mode,
        duration_s: rows.last().map_or(0.0, |r| r.t - t0),
        max_xy_error_m: 0.0,
        rms_xy_error_m: 0.0,
        max_z_error_m: 0.0,
        rms_z_error_m: 0.0,
        max_attitude_error_rad: 0.0,
        max_attitude_error_undisturbed_rad: 0.0,
        max_attitude_error_reported_rad: 0.0,
        u_violations: Violations::default(),
        du_violations: Violations::default(),
        qp_position: Timing::default(),
        qp_attitude: Timing::default(),
        fallbacks: fallbacks.0 + fallbacks.1,
        min_clearance_m: None,
        disturbance_recovery_s: None,
        max_xy_error_undisturbed_m: 0.0,
        completed: false,
        plan_delay_s: 0.0,
        max_tilt_rad: 0.0,
        failures: Vec::new(),
        wall_time_s: wall_time,
        real_time_factor: 0.0,
    };
    let in_window = |t: f64| disturbance_t.is_some_and(|td| t - t0 >= td && t - t0 < td + 0.5);
    let (mut sxy, mut sz) = (0.0, 0.0);
    let mut pos_times = Vec::new();
    let mut att_times = Vec::new();
    let mut last_bad: Option<f64> = None;
    // Measured on the truth: every row of a simulated flight has it.
    for (r, truth) in rows.iter().filter_map(|r| Some((r, r.truth?))) {
        let st = &truth.state;
        let exy = ((st[0] - r.reference[0]).powi(2) + (st[1] - r.reference[1]).powi(2)).sqrt();
        let ez = (st[2] - r.reference[2]).abs();
        s.max_xy_error_m = s.max_xy_error_m.max(exy);
        s.max_z_error_m = s.max_z_error_m.max(ez);
        sxy += exy * exy;
        sz += ez * ez;
        let eatt = (0..3)
            .map(|i| frames::wrap_pi(st[6 + i] - r.target_rpy[i]).abs())
            .fold(0.0, f64::max);
        s.max_attitude_error_rad = s.max_attitude_error_rad.max(eatt);
        let erep = (0..3)
            .map(|i| frames::wrap_pi(truth.reported_rpy[i] - r.target_rpy[i]).abs())
            .fold(0.0, f64::max);
        s.max_attitude_error_reported_rad = s.max_attitude_error_reported_rad.max(erep);
        if !in_window(r.t) {
            s.max_attitude_error_undisturbed_rad = s.max_attitude_error_undisturbed_rad.max(eatt);
            s.max_xy_error_undisturbed_m = s.max_xy_error_undisturbed_m.max(exy);
        }
        if let Some(td) = disturbance_t {
            let e3 = (exy * exy + ez * ez).sqrt();
            if r.t - t0 >= td && e3 >= 0.02 {
                last_bad = Some(r.t - t0);
            }
        }
        if r.position_updated {
            pos_times.push(r.qp_pos_time_s);
            for i in 0..3 {
                s.u_violations
                    .add((r.u_pos[i] - r.u_pos_max[i]).max(r.u_pos_min[i] - r.u_pos[i]));
                s.du_violations.add(r.du_pos[i].abs() - r.du_pos_max[i]);
            }
        }
        if mode == OutputMode::Direct {
            att_times.push(r.qp_att_time_s);
            for i in 0..3 {
                s.u_violations.add(r.tau[i].abs() - r.tau_max[i]);
                s.du_violations.add(r.dtau[i].abs() - r.dtau_max[i]);
            }
        }
        let mut clearance: Option<f64> = None;
        for leg in &cfg.legs {
            // In the corridor while the plan's clock is inside the leg (the
            // planner's corridor constraint holds on that time interval; the
            // paper mission's hairpin at P2 flies its approach beside the
            // corridor, so a geometric slab test would not do).
            if r.plan_t >= leg.t_start && r.plan_t <= leg.t_end {
                let p = Vector3::new(st[0], st[1], st[2]);
                let big_d = if leg.corridor.physical_half_width > 0.0 {
                    leg.corridor.physical_half_width
                } else {
                    leg.corridor.half_width
                };
                let c = big_d - lateral_offset(leg, &p) - st[9];
                clearance = Some(clearance.map_or(c, |m: f64| m.min(c)));
            }
        }
        if let Some(c) = clearance {
            s.min_clearance_m = Some(s.min_clearance_m.map_or(c, |m: f64| m.min(c)));
        }
        let tilt = outcome::tilt_of(st[6], st[7]);
        s.max_tilt_rad = s.max_tilt_rad.max(tilt);
        monitor.sample(r.t - t0, tilt, clearance);
    }
    let n = rows.len().max(1) as f64;
    s.rms_xy_error_m = (sxy / n).sqrt();
    s.rms_z_error_m = (sz / n).sqrt();
    s.qp_position = Timing::of(pos_times);
    s.qp_attitude = Timing::of(att_times);
    if let Some(td) = disturbance_t {
        s.disturbance_recovery_s = Some(last_bad.map_or(0.0, |tb| tb - td + 0.0));
    }
    s.real_time_factor = if wall_time > 0.0 {
        s.duration_s / wall_time
    } else {
        f64::INFINITY
    };
    s
}
