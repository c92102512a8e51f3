//! Verification of a planned trajectory on a fine time grid (1 ms by
//! default): every limit the vehicle has, through the flatness map, and the
//! corridor clearances.

use super::error::{Limit, Violation};
use super::poly::{PolySeg, GRID_NO_POS, GRID_POS, GRID_STRIDE};
use super::problem::Setup;
use super::{CorridorReport, FeasibilityReport};
use crate::planner::Trajectory;
use morphlink_vehicle::{FlatInputs, FlatOutput};
use nalgebra::Vector3;

/// What the time allocation needs besides the report: per leg, how much
/// slower it would have to be flown to meet its tightest limit (> 1: too
/// fast; < 1: slack).
pub(crate) struct Verification {
    pub report: FeasibilityReport,
    pub factors: Factors,
}

/// Per leg, how much slower it would have to be flown to meet its tightest
/// limit (> 1: too fast; < 1: slack), if the leg were only slowed down
/// (velocity ∝ 1/T, acceleration, tilt, thrust and motor-speed deviations
/// ∝ 1/T²).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Factors {
    /// Over every limit.
    pub leg: Vec<f64>,
    /// Over the limits only the flatness map shows (tilt, thrust, motor
    /// speeds), which the planning QP has no rows for.
    pub dynamic: Vec<f64>,
}

/// Grid points from which the grid is checked in two halves on two
/// threads: below it a thread costs more than it saves (a spawn is tens of
/// µs; a point about 0.13 µs).
const PARALLEL_FROM: usize = 2_000;

/// Verify `traj`, whose segment `k` belongs to leg `leg_of_segment[k]`.
/// The slow-down factors are only worked out with `factors` (the time
/// allocation needs them; fixed timing does not): zeros otherwise.
///
/// A long grid is checked in two halves at once and the halves' findings
/// merged: the same report, to the bit, as one pass (every figure is a
/// minimum, maximum, count or first worst point).
pub(crate) fn verify(
    setup: &Setup,
    traj: &Trajectory,
    leg_of_segment: &[usize],
    step: f64,
    factors: bool,
) -> Verification {
    verify_split(setup, traj, leg_of_segment, step, factors, PARALLEL_FROM)
}

/// [`verify`], in two halves from `split_from` grid points on.
fn verify_split(
    setup: &Setup,
    traj: &Trajectory,
    leg_of_segment: &[usize],
    step: f64,
    factors: bool,
    split_from: usize,
) -> Verification {
    let polys: Vec<PolySeg> = traj
        .segments
        .iter()
        .map(|s| PolySeg::new(s.t0, s.duration, &s.control, 4))
        .collect();
    let times: Vec<f64> = grid_times(traj, step).collect();
    let pass = |times: &[f64]| {
        let mut check = Checker::new(setup, factors);
        check.points(&polys, leg_of_segment, traj.yaw, times);
        check
    };
    let check = if times.len() >= split_from {
        let (early, late) = times.split_at(times.len() / 2);
        std::thread::scope(|scope| {
            let second = scope.spawn(|| pass(late));
            let first = pass(early);
            let second = second
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            first.merge(second)
        })
    } else {
        pass(&times)
    };
    check.finish()
}

/// The verification grid from the trajectory's start, and its end when
/// that falls between two grid points.
fn grid_times(traj: &Trajectory, step: f64) -> impl Iterator<Item = f64> {
    let total = traj.end_time();
    let t_start = traj.start_time();
    let count = ((total - t_start) / step + 1e-9).floor() as usize;
    let last_on_grid = t_start + count as f64 * step;
    (0..=count)
        .map(move |j| t_start + j as f64 * step)
        .chain((last_on_grid < total - 1e-12).then_some(total))
}

/// One grid point: position and its derivatives 1..4, arm length and rate.
struct Point {
    t: f64,
    leg: usize,
    pos: [Vector3<f64>; 5],
    arm: [f64; 3],
}

/// The slow-down factor of one grid point: terms that enter it directly
/// (`f`), and those that enter as a square root, kept squared (`f2`).
#[derive(Default)]
struct Slowdown {
    f: f64,
    f2: f64,
    /// The flatness map's terms of `f2` alone.
    d2: f64,
}

impl Slowdown {
    /// A flatness term of `f2` (kept in `d2` too).
    fn dynamic(&mut self, term: f64) {
        self.f2 = self.f2.max(term);
        self.d2 = self.d2.max(term);
    }
}

/// The report being built over the grid, with the vehicle's bounds.
struct Checker<'a> {
    setup: &'a Setup<'a>,
    factors: bool,
    rep: FeasibilityReport,
    corridor_idx: Vec<usize>,
    /// Worst breach per (leg, limit), by excess over the bound relative to it.
    worst: Vec<[Option<(f64, Violation)>; 8]>,
    factor: Vec<f64>,
    dynamic: Vec<f64>,
    /// Tilt is tracked through cos(tilt) = R₃₃ (its acos only where a
    /// breach is noted), and the square-root terms of the slow-down factor
    /// through their squares: the same figures without a libm call per
    /// point beyond the flatness map's own.
    min_cos_tilt: f64,
    cos_tilt_max: f64,
    /// Per leg, the smallest cos(tilt) below cos(tilt_max) and when: the
    /// leg's worst tilt breach, if any, is there (acos is monotone), so its
    /// acos is taken once per leg rather than at every breaching point.
    steepest: Vec<(f64, f64)>,
    /// Squared motor speed range seen, and the squared bounds with a
    /// relative 1e-9 slack so that √ is taken at every point that may breach.
    w2_lo: f64,
    w2_hi: f64,
    w_max_sq_near: f64,
    w_min_sq_near: f64,
}

impl<'a> Checker<'a> {
    fn new(setup: &'a Setup<'a>, factors: bool) -> Self {
        let v = setup.vehicle;
        let nl = setup.legs.len();
        let (w_min, w_max) = v.speed_range();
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
        let cos_tilt_max = v.limits.tilt_max.cos();
        Self {
            setup,
            factors,
            rep,
            corridor_idx,
            worst: vec![Default::default(); nl],
            factor: vec![0.0; nl],
            dynamic: vec![0.0; nl],
            min_cos_tilt: f64::INFINITY,
            cos_tilt_max,
            steepest: vec![(cos_tilt_max, f64::NAN); nl],
            w2_lo: f64::INFINITY,
            w2_hi: f64::NEG_INFINITY,
            w_max_sq_near: w_max * w_max * (1.0 - 1e-9),
            w_min_sq_near: w_min * w_min * (1.0 + 1e-9),
        }
    }

    /// Check the grid points `times` (increasing).
    fn points(&mut self, polys: &[PolySeg], leg_of_segment: &[usize], yaw: f64, times: &[f64]) {
        let setup = self.setup;
        let mut seg = 0;
        for &t in times {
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
            let pt = Point {
                t,
                leg,
                pos: [v3(GRID_POS), v3(0), v3(3), v3(6), v3(9)],
                // l̈ is not needed: FlatInputs reads l and l̇ only.
                arm: [buf[12], buf[13], 0.0],
            };
            let mut slow = Slowdown::default();
            self.kinematics(&pt, &mut slow);
            self.arm(&pt, &mut slow);
            self.flatness(&pt, yaw, &mut slow);
            // The corridor only while flying the leg itself, not its hold.
            if !is_hold(leg_of_segment, seg) {
                self.corridor(&pt);
            }
            if self.factors {
                self.factor[leg] = self.factor[leg].max(slow.f).max(slow.f2.sqrt());
                self.dynamic[leg] = self.dynamic[leg].max(slow.d2.sqrt());
            }
        }
    }

    /// What this pass found merged with a pass over later grid points:
    /// ranges and factors combined, counts added, and of two worst points
    /// the later only when strictly worse (as one pass keeps the first).
    fn merge(mut self, later: Checker) -> Self {
        let (a, b) = (&mut self.rep, &later.rep);
        for k in 0..3 {
            a.max_speed[k] = a.max_speed[k].max(b.max_speed[k]);
            a.max_accel[k] = a.max_accel[k].max(b.max_accel[k]);
        }
        a.max_tilt = a.max_tilt.max(b.max_tilt);
        a.thrust_range = (
            a.thrust_range.0.min(b.thrust_range.0),
            a.thrust_range.1.max(b.thrust_range.1),
        );
        a.arm_range = (
            a.arm_range.0.min(b.arm_range.0),
            a.arm_range.1.max(b.arm_range.1),
        );
        a.max_arm_rate = a.max_arm_rate.max(b.max_arm_rate);
        for (x, y) in a.corridors.iter_mut().zip(&b.corridors) {
            x.min_clearance = x.min_clearance.min(y.min_clearance);
            x.min_margin = x.min_margin.min(y.min_margin);
            x.violations += y.violations;
        }
        for (mine, theirs) in self.worst.iter_mut().zip(later.worst) {
            for (x, y) in mine.iter_mut().zip(theirs) {
                if let Some((e, v)) = y {
                    if x.as_ref().is_none_or(|(ex, _)| e > *ex) {
                        *x = Some((e, v));
                    }
                }
            }
        }
        for (x, y) in self.factor.iter_mut().zip(&later.factor) {
            *x = x.max(*y);
        }
        for (x, y) in self.dynamic.iter_mut().zip(&later.dynamic) {
            *x = x.max(*y);
        }
        self.min_cos_tilt = self.min_cos_tilt.min(later.min_cos_tilt);
        for (x, y) in self.steepest.iter_mut().zip(&later.steepest) {
            if y.0 < x.0 {
                *x = *y;
            }
        }
        self.w2_lo = self.w2_lo.min(later.w2_lo);
        self.w2_hi = self.w2_hi.max(later.w2_hi);
        self
    }

    fn note(&mut self, leg: usize, limit: Limit, value: f64, bound: f64, t: f64) {
        let excess = if value.is_nan() {
            f64::INFINITY
        } else {
            (value - bound).abs() / bound.abs().max(1e-12)
        };
        let slot = &mut self.worst[leg][limit as usize];
        if slot.as_ref().is_none_or(|(e, _)| excess > *e) {
            *slot = Some((
                excess,
                Violation {
                    leg,
                    item: self.setup.legs[leg].item,
                    limit,
                    value,
                    bound,
                    t,
                },
            ));
        }
    }

    /// Velocity and acceleration per axis, and the leg's cruise speed.
    fn kinematics(&mut self, pt: &Point, slow: &mut Slowdown) {
        let lim = &self.setup.vehicle.limits;
        let g = &self.setup.legs[pt.leg];
        let (vmax, amax) = (lim.velocity_max, lim.acceleration_max);
        for a in 0..3 {
            let (vel, acc) = (pt.pos[1][a].abs(), pt.pos[2][a].abs());
            self.rep.max_speed[a] = self.rep.max_speed[a].max(vel);
            self.rep.max_accel[a] = self.rep.max_accel[a].max(acc);
            let vb = g.speed.map_or(vmax[a], |sp| sp.min(vmax[a]));
            if vel > vb * (1.0 + 1e-6) {
                self.note(pt.leg, Limit::Velocity, vel, vb, pt.t);
            }
            if acc > amax[a] * (1.0 + 1e-6) {
                self.note(pt.leg, Limit::Acceleration, acc, amax[a], pt.t);
            }
            if self.factors {
                slow.f = slow.f.max(vel / vb);
                slow.f2 = slow.f2.max(acc / amax[a]);
            }
        }
        if let Some(sp) = g.speed {
            let along = pt.pos[1].dot(&g.dir).abs();
            if along > sp * (1.0 + 1e-6) {
                self.note(pt.leg, Limit::Velocity, along, sp, pt.t);
            }
            if self.factors {
                slow.f = slow.f.max(along / sp);
            }
        }
    }

    /// Arm length and rate.
    fn arm(&mut self, pt: &Point, slow: &mut Slowdown) {
        let arm = &self.setup.vehicle.arm;
        let [l, rate, _] = pt.arm;
        self.rep.arm_range.0 = self.rep.arm_range.0.min(l);
        self.rep.arm_range.1 = self.rep.arm_range.1.max(l);
        self.rep.max_arm_rate = self.rep.max_arm_rate.max(rate.abs());
        if l > arm.max + 1e-9 {
            self.note(pt.leg, Limit::ArmRange, l, arm.max, pt.t);
        }
        if l < arm.min - 1e-9 {
            self.note(pt.leg, Limit::ArmRange, l, arm.min, pt.t);
        }
        if rate.abs() > arm.rate_max * (1.0 + 1e-6) {
            self.note(pt.leg, Limit::ArmRate, rate.abs(), arm.rate_max, pt.t);
        }
        if self.factors {
            slow.f = slow.f.max(rate.abs() / arm.rate_max);
        }
    }

    /// Attitude, thrust and motors through the flatness map's inputs (no
    /// Euler angles: tilt is read as its cosine).
    fn flatness(&mut self, pt: &Point, yaw: f64, slow: &mut Slowdown) {
        let v = self.setup.vehicle;
        let (t_min, t_max) = v.thrust_range();
        let (w_min, w_max) = v.speed_range();
        let (w2_min, w2_max) = v.speed_sq_range();
        let w2_hover = v.hover_speed().powi(2);
        let mg = v.weight();
        let tilt_max = v.limits.tilt_max;
        let (leg, t) = (pt.leg, pt.t);
        let flat = FlatOutput {
            pos: pt.pos,
            yaw: [yaw, 0.0, 0.0],
            arm: pt.arm,
        };
        let st = match FlatInputs::from_flat(v, &flat) {
            Ok(st) => st,
            Err(_) => {
                // Free fall or sideways: no attitude; far past every bound.
                self.note(leg, Limit::Tilt, std::f64::consts::FRAC_PI_2, tilt_max, t);
                self.note(leg, Limit::Thrust, 0.0, t_min, t);
                slow.f = slow.f.max(10.0);
                slow.d2 = slow.d2.max(100.0);
                return;
            }
        };
        let c = st.cos_tilt.clamp(-1.0, 1.0);
        self.min_cos_tilt = self.min_cos_tilt.min(c);
        if c < self.cos_tilt_max && c < self.steepest[leg].0 {
            self.steepest[leg] = (c, t);
        }
        if !self.factors {
        } else if c > 0.0 {
            // tan(tilt) from its cosine.
            slow.dynamic((1.0 - c * c).sqrt() / c / tilt_max.tan());
        } else {
            slow.f = slow.f.max(10.0);
            slow.d2 = slow.d2.max(100.0);
        }
        let th = st.thrust;
        self.rep.thrust_range.0 = self.rep.thrust_range.0.min(th);
        self.rep.thrust_range.1 = self.rep.thrust_range.1.max(th);
        if th > t_max {
            self.note(leg, Limit::Thrust, th, t_max, t);
        } else if th < t_min {
            self.note(leg, Limit::Thrust, th, t_min, t);
        }
        if self.factors {
            slow.dynamic(if th >= mg {
                (th - mg) / (t_max - mg)
            } else {
                (mg - th) / (mg - t_min)
            });
        }
        for &w2 in st.motor_w2.iter() {
            // Below zero (or NaN) there is no speed: 0 rad/s. The range is
            // kept squared (√ is monotone: the same figures) and √ taken
            // only near a bound.
            let w2c = if w2 >= 0.0 { w2 } else { 0.0 };
            self.w2_lo = self.w2_lo.min(w2c);
            self.w2_hi = self.w2_hi.max(w2c);
            if w2c > self.w_max_sq_near {
                let w = w2c.sqrt();
                if w > w_max {
                    self.note(leg, Limit::MotorSpeed, w, w_max, t);
                }
            } else if w2c < self.w_min_sq_near {
                let w = w2c.sqrt();
                if w < w_min {
                    self.note(leg, Limit::MotorSpeed, w, w_min, t);
                }
            }
            if self.factors {
                slow.dynamic(if w2 >= w2_hover {
                    (w2 - w2_hover) / (w2_max - w2_hover)
                } else {
                    (w2_hover - w2) / (w2_hover - w2_min)
                });
            }
        }
    }

    /// Corridor: |offset_a| + l against δ (margin) and D (clearance).
    fn corridor(&mut self, pt: &Point) {
        let g = &self.setup.legs[pt.leg];
        let Some(c) = &g.corridor else {
            return;
        };
        let off = g.lateral * (pt.pos[0] - g.from);
        let worst_off = off.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let l = pt.arm[0];
        let r = &mut self.rep.corridors[self.corridor_idx[pt.leg]];
        let margin = c.half_width - worst_off - l;
        r.min_margin = r.min_margin.min(margin);
        r.min_clearance = r.min_clearance.min(c.physical_half_width - worst_off - l);
        if margin < 0.0 {
            r.violations += 1;
            self.note(pt.leg, Limit::Corridor, worst_off + l, c.half_width, pt.t);
        }
    }

    /// Tilt breaches (one acos per leg), the ranges, the sorted breaches.
    fn finish(mut self) -> Verification {
        let tilt_max = self.setup.vehicle.limits.tilt_max;
        for leg in 0..self.steepest.len() {
            let (c, t) = self.steepest[leg];
            let tilt = c.acos();
            if c < self.cos_tilt_max && tilt > tilt_max + 1e-9 {
                self.note(leg, Limit::Tilt, tilt, tilt_max, t);
            }
        }
        let mut rep = self.rep;
        if self.w2_lo <= self.w2_hi {
            rep.motor_speed_range = (self.w2_lo.sqrt(), self.w2_hi.sqrt());
        }
        if self.min_cos_tilt.is_finite() {
            rep.max_tilt = rep.max_tilt.max(self.min_cos_tilt.acos());
        }
        let mut violations: Vec<Violation> = self
            .worst
            .into_iter()
            .flat_map(|w| w.into_iter().flatten().map(|(_, v)| v))
            .collect();
        violations.sort_by_key(|a| (a.leg, a.limit.priority()));
        rep.violations = violations;
        Verification {
            report: rep,
            factors: Factors {
                leg: self.factor,
                dynamic: self.dynamic,
            },
        }
    }
}

/// A hold segment follows a segment of the same leg.
fn is_hold(leg_of_segment: &[usize], seg: usize) -> bool {
    seg > 0 && leg_of_segment[seg - 1] == leg_of_segment[seg]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Corridor, Leg};
    use crate::planner::{plan, problem::validate, PlannerConfig, StartState};
    use morphlink_vehicle::Vehicle;

    /// The paper mission's waypoints, 1.6 s legs (too fast: breaches of
    /// several limits on several legs, so every merged figure is used).
    fn fast_paper() -> Vec<Leg> {
        let c = Corridor {
            half_width: 0.15,
            physical_half_width: 0.20,
            samples: 0,
        };
        [
            (7.5, 5.0, -1.8),
            (4.5, 14.0, -3.3),
            (5.0, 10.0, -5.0),
            (6.0, 4.5, -5.5),
            (0.0, 0.0, -1.0),
        ]
        .iter()
        .enumerate()
        .map(|(i, &(n, e, d))| Leg {
            corridor: (i == 2).then_some(c),
            duration: Some(1.6),
            ..Leg::straight(i as u16 + 2, Vector3::new(n, e, d), None)
        })
        .collect()
    }

    #[test]
    fn two_halves_report_what_one_pass_does() {
        let v = Vehicle::paper();
        let start = StartState::hover(Vector3::new(0.0, 0.0, -1.0), v.arm.max);
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        let legs = fast_paper();
        let p = plan(&v, &start, &legs, &cfg).expect("the paper legs plan");
        let setup = validate(&v, &start, &legs, &cfg).expect("valid");
        let owner: Vec<usize> = (0..legs.len()).collect();
        let times: Vec<f64> = grid_times(&p.trajectory, 1e-3).collect();
        assert!(times.len() >= PARALLEL_FROM, "{} points", times.len());
        let split = verify(&setup, &p.trajectory, &owner, 1e-3, true);
        let one = verify_split(&setup, &p.trajectory, &owner, 1e-3, true, usize::MAX);
        assert!(
            split.report.violations.len() >= 3,
            "{:?}",
            split.report.violations
        );
        assert_eq!(split.report, one.report);
        assert_eq!(split.factors, one.factors);
    }

    /// The dynamic factor is the tilt, thrust and motor speeds' part of the
    /// leg's factor: above 1 on exactly the legs that break one of them,
    /// never above the factor over every limit.
    #[test]
    fn the_dynamic_factor_counts_tilt_thrust_and_motors_alone() {
        let v = Vehicle::paper();
        let start = StartState::hover(Vector3::new(0.0, 0.0, -1.0), v.arm.max);
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        // Slower legs in between: the corridor leg keeps its tilt, thrust
        // and motors (not its velocity bound).
        let mut legs = fast_paper();
        for i in [1, 3] {
            legs[i].duration = Some(6.0);
        }
        let p = plan(&v, &start, &legs, &cfg).expect("the paper legs plan");
        let setup = validate(&v, &start, &legs, &cfg).expect("valid");
        let owner: Vec<usize> = (0..legs.len()).collect();
        let ver = verify(&setup, &p.trajectory, &owner, 1e-3, true);
        let flat = |l: Limit| matches!(l, Limit::Tilt | Limit::Thrust | Limit::MotorSpeed);
        let mut seen = [false; 2];
        for (leg, (&d, &f)) in ver.factors.dynamic.iter().zip(&ver.factors.leg).enumerate() {
            let breaks = ver
                .report
                .violations
                .iter()
                .any(|b| b.leg == leg && flat(b.limit));
            assert_eq!(d > 1.0, breaks, "leg {leg}: dynamic {d}");
            assert!(d <= f, "leg {leg}: dynamic {d} > {f}");
            seen[usize::from(breaks)] = true;
        }
        // Both kinds of leg are in the plan, and a leg with slack has a
        // factor that says how much.
        assert_eq!(seen, [true, true], "{:?}", ver.factors);
        assert!(ver.factors.dynamic.iter().all(|&d| d > 0.0));
        // The velocity bound, far broken here, is not in it.
        assert!(ver.factors.leg[2] > 1.0 && ver.factors.dynamic[2] < 1.0);
    }
}
