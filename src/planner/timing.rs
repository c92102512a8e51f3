//! Automatic time allocation: the shortest leg durations whose plan keeps
//! every limit on the verification grid.
//!
//! Start from a per-axis trapezoid estimate (rest to rest at the vehicle's
//! velocity and acceleration bounds), then iterate: solve, verify, and scale
//! each free leg by how far its tightest limit is from binding (a leg that
//! breaks a limit is stretched, a slack leg shrunk), keeping the shortest
//! plan that breaks nothing. Velocity and acceleration bounds are QP rows,
//! so a leg whose rows bind counts as binding; tilt, thrust and motor speeds
//! are only known through the flatness map on the grid.

use super::error::PlanError;
use super::qp::Setup;
use super::{evaluate, refusals, to_plan_error, Counts, Plan, PlannerConfig};

/// Rest-to-rest time over `d` with speed `v` and acceleration `a` (trapezoid).
fn trapezoid(d: f64, v: f64, a: f64) -> f64 {
    let d = d.abs();
    if d * a <= v * v {
        2.0 * (d / a).sqrt()
    } else {
        d / v + v / a
    }
}

fn initial(setup: &Setup) -> Vec<f64> {
    let lim = &setup.vehicle.limits;
    setup
        .legs
        .iter()
        .map(|g| {
            g.duration.unwrap_or_else(|| {
                let delta = g.to - g.from;
                let t = (0..3)
                    .map(|a| {
                        let v = g
                            .speed
                            .map_or(lim.velocity_max[a], |s| s.min(lim.velocity_max[a]));
                        trapezoid(delta[a], v, lim.acceleration_max[a])
                    })
                    .fold(0.0f64, f64::max);
                // Phase 1 scales this down when the legs flown through need
                // less than rest to rest; never below the average-speed bound.
                let avg = (0..3)
                    .map(|a| delta[a].abs() / lim.velocity_max[a])
                    .fold(0.0f64, f64::max);
                t.max(1.2 * avg).max(0.2)
            })
        })
        .collect()
}

pub(crate) fn allocate(fine: &Setup) -> Result<Plan, PlanError> {
    // Search on a coarser grid (cheaper verification, fewer sampled rows),
    // then confirm the result on the configured one.
    let coarse_cfg = PlannerConfig {
        verify_step: fine.cfg.verify_step.max(SEARCH_STEP),
        export_qp: false,
        ..fine.cfg.clone()
    };
    let coarse = Setup {
        vehicle: fine.vehicle,
        start: fine.start,
        legs: fine.legs.clone(),
        cfg: &coarse_cfg,
        degree: fine.degree,
    };
    let setup = &coarse;
    let free: Vec<bool> = setup.legs.iter().map(|g| g.duration.is_none()).collect();
    let base = initial(setup);
    let mut search = Search {
        setup,
        counts: Counts::default(),
        evaluations: 0,
        last_reason: String::from("no solution tried"),
        last: None,
    };
    let scaled = |lambda: f64| -> Vec<f64> {
        base.iter()
            .zip(&free)
            .map(|(&t, &f)| if f { t * lambda } else { t })
            .collect()
    };

    // Phase 1: one common factor on the estimate's shape. Grow it until a
    // plan keeps every limit, then bisect down towards the shortest one.
    let mut hi = 1.0;
    let mut best = loop {
        if let Some(p) = search.feasible(&scaled(hi)) {
            break Some(p);
        }
        if search.evaluations >= PHASE1_GROWTH || !free.iter().any(|f| *f) {
            break None;
        }
        hi *= 1.2;
    };
    let Some((_, mut best_factor)) = best.take() else {
        return search.fail(fine, hi);
    };
    let mut best_t = scaled(hi);
    let mut lo = if search.evaluations == 1 {
        0.5
    } else {
        hi / 1.2
    };
    for _ in 0..BISECTIONS {
        let mid = 0.5 * (lo + hi);
        match search.feasible(&scaled(mid)) {
            Some((_, f)) => {
                hi = mid;
                best_factor = f;
                best_t = scaled(mid);
            }
            None => lo = mid,
        }
    }

    // Phase 2: shrink legs one at a time (the slackest first: lowest factor
    // of its tightest limit), keeping each step that still breaks nothing.
    for step in [0.85, 0.93, 0.97] {
        let mut order: Vec<usize> = (0..best_t.len()).filter(|&i| free[i]).collect();
        order.sort_by(|&a, &b| best_factor[a].total_cmp(&best_factor[b]));
        for i in order {
            loop {
                if search.evaluations >= MAX_EVALUATIONS {
                    break;
                }
                let mut t = best_t.clone();
                t[i] *= step;
                match search.feasible(&t) {
                    Some((_, f)) => {
                        best_factor = f;
                        best_t = t;
                    }
                    None => break,
                }
            }
        }
    }
    confirm(fine, &free, best_t, &mut search.counts)
}

/// The coarse search's durations on the configured grid; a leg that now
/// breaks a limit between the coarse points is stretched a little.
fn confirm(
    fine: &Setup,
    free: &[bool],
    mut t: Vec<f64>,
    counts: &mut Counts,
) -> Result<Plan, PlanError> {
    let mut reason = String::new();
    for _ in 0..8 {
        match evaluate(fine, &t, true, false, counts) {
            Ok((mut p, _)) if p.report.violations.is_empty() => {
                p.stats.qp_solves = counts.solves;
                p.stats.solve_time_ms = counts.solve_ms;
                return Ok(p);
            }
            Ok((p, _)) => {
                reason = p.report.violations[0].to_string();
                for v in &p.report.violations {
                    if free[v.leg] {
                        t[v.leg] *= 1.01;
                    }
                }
            }
            Err(e) => {
                reason = to_plan_error(fine, e).to_string();
                t.iter_mut()
                    .zip(free)
                    .filter(|(_, f)| **f)
                    .for_each(|(x, _)| *x *= 1.01);
            }
        }
    }
    Err(PlanError::TimingNotFound {
        iterations: counts.solves,
        last: reason,
    })
}

/// Verification grid of the search, s (the result is confirmed on the
/// configured grid).
const SEARCH_STEP: f64 = 5e-3;
/// Evaluations in the growth part of phase 1 before giving up.
const PHASE1_GROWTH: usize = 12;
/// Bisection steps on the common factor.
const BISECTIONS: usize = 6;
/// Solve-and-verify evaluations in all.
const MAX_EVALUATIONS: usize = 48;

struct Search<'a, 'b> {
    setup: &'a Setup<'b>,
    counts: Counts,
    evaluations: usize,
    last_reason: String,
    /// The last plan solved (breaking limits), for `ignore_dynamics`.
    last: Option<Plan>,
}

impl Search<'_, '_> {
    /// A plan for `t` that breaks no limit at all, if there is one.
    fn feasible(&mut self, t: &[f64]) -> Option<(Plan, Vec<f64>)> {
        self.evaluations += 1;
        match evaluate(self.setup, t, true, true, &mut self.counts) {
            Ok((plan, factor)) => {
                if plan.report.violations.is_empty() {
                    Some((plan, factor))
                } else {
                    self.last_reason = plan.report.violations[0].to_string();
                    self.last = Some(plan);
                    None
                }
            }
            Err(e) => {
                self.last_reason = to_plan_error(self.setup, e).to_string();
                None
            }
        }
    }

    fn fail(mut self, fine: &Setup, lambda: f64) -> Result<Plan, PlanError> {
        let last = self.last.take().and_then(|p| {
            // Report on the configured grid.
            let t: Vec<f64> = p.legs.iter().map(|l| l.t_end - l.t_start).collect();
            evaluate(fine, &t, true, false, &mut self.counts)
                .ok()
                .map(|(p, _)| p)
        });
        match last {
            // With ignore_dynamics a plan that only breaks dynamic limits is
            // still returned, its breaches reported.
            Some(mut p) if refusals(fine, &p.report).is_empty() => {
                p.stats.qp_solves = self.counts.solves;
                p.stats.solve_time_ms = self.counts.solve_ms;
                Ok(p)
            }
            _ => Err(PlanError::TimingNotFound {
                iterations: self.evaluations,
                last: format!(
                    "{} (durations up to {lambda:.2}× the kinematic estimate)",
                    self.last_reason
                ),
            }),
        }
    }
}
