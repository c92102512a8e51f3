//! Verification of a planned trajectory on a fine time grid (1 ms by
//! default): every limit the vehicle has, through the flatness map, and the
//! corridor clearances.

use super::bernstein::to_power;
use super::error::{Limit, Violation};
use super::qp::Setup;
use super::{CorridorReport, FeasibilityReport};
use crate::planner::Trajectory;
use morphlink_vehicle::{FlatInputs, FlatOutput};
use nalgebra::Vector3;

/// Channels of [`PolySeg::grid_values`], in this order: velocity,
/// acceleration, jerk and snap (x, y, z each), arm length and rate, then
/// position (x, y, z) and one zero so that pairs of channels line up.
const GRID_STRIDE: usize = 18;
/// The channels every grid point needs: everything but the position.
const GRID_NO_POS: usize = 14;
const GRID_POS: usize = 14;

/// A segment in the power basis of s, with derivative tables up to
/// `max_order` already scaled to time derivatives: fast to evaluate on a
/// dense grid (Horner) without allocating.
pub(crate) struct PolySeg {
    pub t0: f64,
    pub duration: f64,
    np1: usize,
    orders: usize,
    /// coef[((dim · (orders+1)) + order) · np1 + j]
    coef: Vec<f64>,
    /// The verification grid's channels (see `GRID_STRIDE`), transposed:
    /// grid[j · GRID_STRIDE + channel], for a table with `max_order` ≥ 4.
    grid: Vec<f64>,
}

impl PolySeg {
    pub fn new(t0: f64, duration: f64, control: &[Vec<f64>; 4], max_order: usize) -> Self {
        let np1 = control[0].len();
        let orders = max_order + 1;
        let mut coef = vec![0.0; 4 * orders * np1];
        for (dim, c) in control.iter().enumerate() {
            let mut a = to_power(c);
            for k in 0..orders {
                let scale = duration.powi(-(k as i32));
                for (j, v) in a.iter().enumerate() {
                    coef[(dim * orders + k) * np1 + j] = v * scale;
                }
                // d/ds of Σ a_j s^j.
                a = (1..a.len()).map(|j| a[j] * j as f64).collect();
                if a.is_empty() {
                    break;
                }
            }
        }
        let mut grid = Vec::new();
        if orders >= 5 {
            let channels: [(usize, usize); GRID_STRIDE - 1] = [
                (0, 1),
                (1, 1),
                (2, 1),
                (0, 2),
                (1, 2),
                (2, 2),
                (0, 3),
                (1, 3),
                (2, 3),
                (0, 4),
                (1, 4),
                (2, 4),
                (3, 0),
                (3, 1),
                (0, 0),
                (1, 0),
                (2, 0),
            ];
            grid = vec![0.0; GRID_STRIDE * np1];
            for (ch, &(dim, order)) in channels.iter().enumerate() {
                for j in 0..np1 {
                    grid[j * GRID_STRIDE + ch] = coef[(dim * orders + order) * np1 + j];
                }
            }
        }
        Self {
            t0,
            duration,
            np1,
            orders,
            coef,
            grid,
        }
    }

    /// The first `K` grid channels at s (`K` = `GRID_NO_POS` or
    /// `GRID_STRIDE`): one Horner pass over a fixed-size array, so the
    /// multiply-add chains run side by side (vectorized).
    fn grid_values<const K: usize>(&self, s: f64) -> [f64; K] {
        debug_assert!(K <= GRID_STRIDE && !self.grid.is_empty());
        let mut out = [0.0; K];
        for c in self.grid.chunks_exact(GRID_STRIDE).rev() {
            for (o, &cj) in out.iter_mut().zip(&c[..K]) {
                *o = *o * s + cj;
            }
        }
        out
    }

    /// Time derivative `order` of `dim` at normalized time s.
    pub fn value(&self, dim: usize, order: usize, s: f64) -> f64 {
        if order >= self.orders {
            return 0.0;
        }
        let c = &self.coef[(dim * self.orders + order) * self.np1..][..self.np1];
        c.iter().rev().fold(0.0, |acc, &v| acc * s + v)
    }
}

/// What the time allocation needs besides the report: per leg, how much
/// slower it would have to be flown to meet its tightest limit (> 1: too
/// fast; < 1: slack).
pub(crate) struct Verification {
    pub report: FeasibilityReport,
    pub leg_factor: Vec<f64>,
}

/// Verify `traj`, whose segment `k` belongs to leg `leg_of_segment[k]`.
/// The slow-down factors are only worked out with `factors` (the time
/// allocation needs them; fixed timing does not): zeros otherwise.
pub(crate) fn verify(
    setup: &Setup,
    traj: &Trajectory,
    leg_of_segment: &[usize],
    step: f64,
    factors: bool,
) -> Verification {
    let v = setup.vehicle;
    let nl = setup.legs.len();
    let polys: Vec<PolySeg> = traj
        .segments
        .iter()
        .map(|s| PolySeg::new(s.t0, s.duration, &s.control, 4))
        .collect();
    let (t_min, t_max) = v.thrust_range();
    let (w_min, w_max) = v.speed_range();
    let (w2_min, w2_max) = v.speed_sq_range();
    let w2_hover = v.hover_speed().powi(2);
    let mg = v.weight();
    let tilt_max = v.limits.tilt_max;
    let tan_tilt_max = tilt_max.tan();
    let vmax = v.limits.velocity_max;
    let amax = v.limits.acceleration_max;

    let mut rep = FeasibilityReport {
        max_speed: [0.0; 3],
        max_accel: [0.0; 3],
        max_tilt: 0.0,
        thrust_range: (f64::INFINITY, f64::NEG_INFINITY),
        motor_speed_range: (f64::INFINITY, f64::NEG_INFINITY),
        arm_range: (f64::INFINITY, f64::NEG_INFINITY),
        max_arm_rate: 0.0,
        corridors: Vec::new(),
        violations: Vec::new(),
    };
    let mut corridor_idx = vec![usize::MAX; nl];
    for (i, g) in setup.legs.iter().enumerate() {
        if g.corridor.is_some() {
            corridor_idx[i] = rep.corridors.len();
            rep.corridors.push(CorridorReport {
                leg: i,
                min_clearance: f64::INFINITY,
                min_margin: f64::INFINITY,
                violations: 0,
            });
        }
    }
    // Worst breach per (leg, limit), by excess over the bound relative to it.
    let mut worst: Vec<[Option<(f64, Violation)>; 8]> = vec![Default::default(); nl];
    let mut factor = vec![0.0f64; nl];
    let mut note = |leg: usize, limit: Limit, value: f64, bound: f64, t: f64| {
        let excess = if value.is_nan() {
            f64::INFINITY
        } else {
            (value - bound).abs() / bound.abs().max(1e-12)
        };
        let slot = &mut worst[leg][limit as usize];
        if slot.as_ref().is_none_or(|(e, _)| excess > *e) {
            *slot = Some((
                excess,
                Violation {
                    leg,
                    item: setup.legs[leg].item,
                    limit,
                    value,
                    bound,
                    t,
                },
            ));
        }
    };

    let total = traj.end_time();
    let t_start = traj.start_time();
    let count = ((total - t_start) / step + 1e-9).floor() as usize;
    // The grid, and the end when it falls between two grid points.
    let last_on_grid = t_start + count as f64 * step;
    let times = (0..=count)
        .map(|j| t_start + j as f64 * step)
        .chain((last_on_grid < total - 1e-12).then_some(total));
    let mut seg = 0;
    // Tilt is tracked through cos(tilt) = R₃₃ (its acos only where a
    // breach is noted), and the square-root terms of the slow-down factor
    // through their squares: the same figures without a libm call per
    // point beyond the flatness map's own.
    let mut min_cos_tilt = f64::INFINITY;
    let cos_tilt_max = tilt_max.cos();
    // Per leg, the smallest cos(tilt) below cos(tilt_max) and when: the
    // leg's worst tilt breach, if any, is there (acos is monotone), so its
    // acos is taken once per leg rather than at every breaching point.
    let mut steepest = vec![(cos_tilt_max, f64::NAN); nl];
    // Squared motor speed range seen, and the squared bounds with a relative
    // 1e-9 slack so that √ is taken at every point that may breach.
    let (mut w2_lo, mut w2_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let w_max_sq_near = w_max * w_max * (1.0 - 1e-9);
    let w_min_sq_near = w_min * w_min * (1.0 + 1e-9);
    for t in times {
        while seg + 1 < polys.len() && t > polys[seg].t0 + polys[seg].duration {
            seg += 1;
        }
        let p = &polys[seg];
        let leg = leg_of_segment[seg];
        let g = &setup.legs[leg];
        let s = ((t - p.t0) / p.duration).clamp(0.0, 1.0);
        // The position only where a corridor is checked: nothing else
        // reads it (the flatness map starts from the acceleration).
        let buf: [f64; GRID_STRIDE] = if g.corridor.is_some() {
            p.grid_values(s)
        } else {
            let b: [f64; GRID_NO_POS] = p.grid_values(s);
            std::array::from_fn(|c| if c < GRID_NO_POS { b[c] } else { 0.0 })
        };
        let v3 = |c: usize| Vector3::new(buf[c], buf[c + 1], buf[c + 2]);
        let pos: [Vector3<f64>; 5] = [v3(GRID_POS), v3(0), v3(3), v3(6), v3(9)];
        // l̈ is not needed: FlatInputs reads l and l̇ only.
        let arm = [buf[12], buf[13], 0.0];
        let flat = FlatOutput {
            pos,
            yaw: [traj.yaw, 0.0, 0.0],
            arm,
        };
        let mut f = 0.0f64;
        // Terms entering f as a square root, kept squared.
        let mut f2 = 0.0f64;

        // Kinematics per axis (and the leg's cruise speed).
        for a in 0..3 {
            let (vel, acc) = (pos[1][a].abs(), pos[2][a].abs());
            rep.max_speed[a] = rep.max_speed[a].max(vel);
            rep.max_accel[a] = rep.max_accel[a].max(acc);
            let vb = g.speed.map_or(vmax[a], |sp| sp.min(vmax[a]));
            if vel > vb * (1.0 + 1e-6) {
                note(leg, Limit::Velocity, vel, vb, t);
            }
            if acc > amax[a] * (1.0 + 1e-6) {
                note(leg, Limit::Acceleration, acc, amax[a], t);
            }
            if factors {
                f = f.max(vel / vb);
                f2 = f2.max(acc / amax[a]);
            }
        }
        if let Some(sp) = g.speed {
            let along = pos[1].dot(&g.dir).abs();
            if along > sp * (1.0 + 1e-6) {
                note(leg, Limit::Velocity, along, sp, t);
            }
            if factors {
                f = f.max(along / sp);
            }
        }

        // Arm.
        rep.arm_range.0 = rep.arm_range.0.min(arm[0]);
        rep.arm_range.1 = rep.arm_range.1.max(arm[0]);
        rep.max_arm_rate = rep.max_arm_rate.max(arm[1].abs());
        if arm[0] > v.arm.max + 1e-9 {
            note(leg, Limit::ArmRange, arm[0], v.arm.max, t);
        }
        if arm[0] < v.arm.min - 1e-9 {
            note(leg, Limit::ArmRange, arm[0], v.arm.min, t);
        }
        if arm[1].abs() > v.arm.rate_max * (1.0 + 1e-6) {
            note(leg, Limit::ArmRate, arm[1].abs(), v.arm.rate_max, t);
        }
        if factors {
            f = f.max(arm[1].abs() / v.arm.rate_max);
        }

        // Attitude, thrust and motors through the flatness map's inputs
        // (no Euler angles: tilt is read as its cosine).
        match FlatInputs::from_flat(v, &flat) {
            Ok(st) => {
                let c = st.cos_tilt.clamp(-1.0, 1.0);
                min_cos_tilt = min_cos_tilt.min(c);
                if c < cos_tilt_max && c < steepest[leg].0 {
                    steepest[leg] = (c, t);
                }
                if !factors {
                } else if c > 0.0 {
                    // tan(tilt) from its cosine.
                    f2 = f2.max((1.0 - c * c).sqrt() / c / tan_tilt_max);
                } else {
                    f = f.max(10.0);
                }
                let th = st.thrust;
                rep.thrust_range.0 = rep.thrust_range.0.min(th);
                rep.thrust_range.1 = rep.thrust_range.1.max(th);
                if th > t_max {
                    note(leg, Limit::Thrust, th, t_max, t);
                } else if th < t_min {
                    note(leg, Limit::Thrust, th, t_min, t);
                }
                if factors {
                    f2 = f2.max(if th >= mg {
                        (th - mg) / (t_max - mg)
                    } else {
                        (mg - th) / (mg - t_min)
                    });
                }
                for &w2 in st.motor_w2.iter() {
                    // Below zero (or NaN) there is no speed: 0 rad/s. The
                    // range is kept squared (√ is monotone: the same figures)
                    // and √ taken only near a bound.
                    let w2c = if w2 >= 0.0 { w2 } else { 0.0 };
                    w2_lo = w2_lo.min(w2c);
                    w2_hi = w2_hi.max(w2c);
                    if w2c > w_max_sq_near {
                        let w = w2c.sqrt();
                        if w > w_max {
                            note(leg, Limit::MotorSpeed, w, w_max, t);
                        }
                    } else if w2c < w_min_sq_near {
                        let w = w2c.sqrt();
                        if w < w_min {
                            note(leg, Limit::MotorSpeed, w, w_min, t);
                        }
                    }
                    if factors {
                        f2 = f2.max(if w2 >= w2_hover {
                            (w2 - w2_hover) / (w2_max - w2_hover)
                        } else {
                            (w2_hover - w2) / (w2_hover - w2_min)
                        });
                    }
                }
            }
            Err(_) => {
                // Free fall or sideways: no attitude; far past every bound.
                note(leg, Limit::Tilt, std::f64::consts::FRAC_PI_2, tilt_max, t);
                note(leg, Limit::Thrust, 0.0, t_min, t);
                f = f.max(10.0);
            }
        }

        // Corridor: |offset_a| + l against δ (margin) and D (clearance).
        if let Some(c) = &g.corridor {
            // Only while flying the leg itself, not its hold.
            if !is_hold(leg_of_segment, seg) {
                let off = g.lateral * (pos[0] - g.from);
                let worst_off = off.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                let r = &mut rep.corridors[corridor_idx[leg]];
                let margin = c.half_width - worst_off - arm[0];
                r.min_margin = r.min_margin.min(margin);
                r.min_clearance = r
                    .min_clearance
                    .min(c.physical_half_width - worst_off - arm[0]);
                if margin < 0.0 {
                    r.violations += 1;
                    note(leg, Limit::Corridor, worst_off + arm[0], c.half_width, t);
                }
            }
        }
        if factors {
            factor[leg] = factor[leg].max(f).max(f2.sqrt());
        }
    }
    for (leg, &(c, t)) in steepest.iter().enumerate() {
        let tilt = c.acos();
        if c < cos_tilt_max && tilt > tilt_max + 1e-9 {
            note(leg, Limit::Tilt, tilt, tilt_max, t);
        }
    }
    if w2_lo <= w2_hi {
        rep.motor_speed_range = (w2_lo.sqrt(), w2_hi.sqrt());
    }
    if min_cos_tilt.is_finite() {
        rep.max_tilt = rep.max_tilt.max(min_cos_tilt.acos());
    }
    let mut violations: Vec<Violation> = worst
        .into_iter()
        .flat_map(|w| w.into_iter().flatten().map(|(_, v)| v))
        .collect();
    violations.sort_by_key(|a| (a.leg, a.limit.priority()));
    rep.violations = violations;
    Verification {
        report: rep,
        leg_factor: factor,
    }
}

/// A hold segment follows a segment of the same leg.
fn is_hold(leg_of_segment: &[usize], seg: usize) -> bool {
    seg > 0 && leg_of_segment[seg - 1] == leg_of_segment[seg]
}
