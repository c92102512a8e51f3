//! The reference time allocation (`--timing search`): a search that
//! re-solves the whole constrained QP for every trial timing.
//!
//! Phase 1 grows one common factor on the trapezoid estimate until a plan
//! keeps every limit, then bisects it down; phase 2 shrinks the legs one at
//! a time (the slackest first, in steps of 15, 7 and 3 %), keeping each step
//! that still breaks nothing. About 50 trial timings, each a full "solve,
//! check, add" QP and a verification: hundreds of Clarabel solves. Kept as
//! the yardstick the fast allocation (`fast`) is measured against.

use super::{coarse_config, confirm, give_up, initial, with_config};
use crate::planner::error::PlanError;
use crate::planner::problem::Setup;
use crate::planner::{evaluate, to_plan_error, Counts, Plan, PlanProgress};
use std::ops::ControlFlow;

pub(crate) fn allocate(
    fine: &Setup,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
) -> Result<Plan, PlanError> {
    // Search on a coarser grid (cheaper verification, fewer sampled rows),
    // then confirm the result on the configured one.
    let coarse_cfg = coarse_config(fine.cfg);
    let coarse = with_config(fine, &coarse_cfg);
    let setup = &coarse;
    let free: Vec<bool> = setup.legs.iter().map(|g| g.duration.is_none()).collect();
    let base = initial(setup, false);
    let mut search = Search {
        setup,
        counts: Counts::default(),
        evaluations: 0,
        last_reason: String::from("no solution tried"),
        last: None,
        progress,
        best_total: None,
        stopped: false,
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
        if search.stopped || search.evaluations >= PHASE1_GROWTH || !free.iter().any(|f| *f) {
            break None;
        }
        hi *= 1.2;
    };
    if search.stopped {
        return Err(PlanError::Cancelled);
    }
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
    if search.stopped {
        return Err(PlanError::Cancelled);
    }
    confirm(
        fine,
        &free,
        best_t,
        None,
        &mut search.counts,
        &mut Vec::new(),
    )
}

/// Evaluations in the growth part of phase 1 before giving up.
const PHASE1_GROWTH: usize = 12;
/// Bisection steps on the common factor.
const BISECTIONS: usize = 6;
/// Solve-and-verify evaluations in all.
const MAX_EVALUATIONS: usize = 48;

struct Search<'a, 'b, 'p> {
    setup: &'a Setup<'b>,
    progress: &'p mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
    /// The caller stopped the search: no timing is tried any more.
    stopped: bool,
    /// Shortest total of a timing that kept every limit so far, s.
    best_total: Option<f64>,
    counts: Counts,
    evaluations: usize,
    last_reason: String,
    /// The last plan solved (breaking limits), for `ignore_dynamics`.
    last: Option<Plan>,
}

impl Search<'_, '_, '_> {
    /// A plan for `t` that breaks no limit at all, if there is one.
    fn feasible(&mut self, t: &[f64]) -> Option<(Plan, Vec<f64>)> {
        if self.stopped {
            return None;
        }
        self.evaluations += 1;
        let result = self.try_timing(t);
        self.stopped = (self.progress)(PlanProgress {
            trials: self.evaluations,
            max_trials: MAX_EVALUATIONS,
            best_total_s: self.best_total,
        })
        .is_break();
        result
    }

    fn try_timing(&mut self, t: &[f64]) -> Option<(Plan, Vec<f64>)> {
        match evaluate(self.setup, t, true, true, &mut self.counts) {
            Ok((plan, factors)) => {
                if plan.report.violations.is_empty() {
                    let total: f64 = t.iter().sum();
                    self.best_total = Some(self.best_total.map_or(total, |b| b.min(total)));
                    Some((plan, factors.leg))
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
        let reason = format!(
            "{} (durations up to {lambda:.2}× the kinematic estimate)",
            self.last_reason
        );
        give_up(
            fine,
            self.last.take(),
            &mut self.counts,
            self.evaluations,
            reason,
        )
    }
}
