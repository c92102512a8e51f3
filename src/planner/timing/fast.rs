//! The fast time allocation (default): every leg searches its own
//! shortest duration at the same time, sharing each trial solve.
//!
//! The reference search shrinks one leg per trial; here one trial tries a
//! shrink on every leg at once, each by its own step (10 % first). A trial
//! that keeps every limit is taken whole. One that breaks limits names the
//! legs to blame (those whose limits broke, or that the QP's infeasibility
//! certificate weighs: on the paper mission the binding limits are the
//! QP's own velocity and acceleration rows, which no slow-down factor can
//! see coming), and only those go back and halve their step. A leg is done
//! when its step is below 0.7 %. So the trials needed grow with the
//! halvings of one leg's step, not with the number of legs.
//!
//! Each trial also starts from the previous trial's grid rows (velocity,
//! acceleration, corridor samples where they bound), so that its "solve,
//! check, add" rounds do not rediscover them one round at a time. The
//! result is confirmed on the configured grid like the search's.

use super::{coarse_config, confirm, give_up, initial, with_config};
use crate::planner::error::PlanError;
use crate::planner::problem::Setup;
use crate::planner::qp::SolveError;
use crate::planner::rows::GridRow;
use crate::planner::{evaluate_warm, to_plan_error, Counts, Plan, PlanProgress};

/// Most trial timings before the best one found is taken.
const MAX_TRIALS: usize = 24;
/// Trials that stretch every free leg before giving up on finding one
/// timing that keeps every limit.
const MAX_GROWTH: usize = 10;
/// Growth of every free leg while no timing has kept every limit.
const GROW: f64 = 1.15;
/// First shrink tried on each leg.
const FIRST_STEP: f64 = 0.9;
/// A leg is done when its shrink step is this close to 1.
const FINEST_STEP: f64 = 0.993;

/// One free leg's line search: the shrink factor it tries next.
#[derive(Debug, Clone, Copy)]
struct LegSearch {
    step: f64,
}

impl LegSearch {
    fn done(&self) -> bool {
        self.step >= FINEST_STEP
    }

    /// The shrink broke a limit: try half of it (in log) next time.
    fn refine(&mut self) {
        self.step = self.step.sqrt();
    }
}

pub(crate) fn allocate(
    fine: &Setup,
    progress: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    let coarse_cfg = coarse_config(fine.cfg);
    let setup = with_config(fine, &coarse_cfg);
    let nl = setup.legs.len();
    let free: Vec<bool> = setup.legs.iter().map(|g| g.duration.is_none()).collect();
    let mut trial = Trial {
        setup: &setup,
        counts: Counts::default(),
        warm: Vec::new(),
        trials: 0,
        last: None,
        reason: String::from("no solution tried"),
        best: None,
        progress,
    };

    // A timing that keeps every limit: the estimate, stretched as needed.
    let mut t = initial(&setup);
    let mut best = loop {
        match trial.run(&t) {
            Outcome::Clean => break Some(t.clone()),
            _ if trial.trials >= MAX_GROWTH => break None,
            _ => t
                .iter_mut()
                .zip(&free)
                .filter(|(_, f)| **f)
                .for_each(|(x, _)| *x *= GROW),
        }
    };
    let Some(mut best_t) = best.take() else {
        let Trial {
            mut counts,
            last,
            trials,
            reason,
            ..
        } = trial;
        return give_up(fine, last, &mut counts, trials, reason);
    };

    // Then every leg shrinks at once, each by its own step: a trial that
    // keeps every limit is taken whole; one that breaks limits takes the
    // legs it blames back to their best duration and halves their step
    // (the others try their shrink again with them).
    let mut search: Vec<Option<LegSearch>> = (0..nl)
        .map(|i| free[i].then_some(LegSearch { step: FIRST_STEP }))
        .collect();
    let mut t = best_t.clone();
    let shrink_all = |t: &mut Vec<f64>, search: &[Option<LegSearch>], best_t: &[f64]| {
        for i in 0..nl {
            if let Some(ls) = search[i].filter(|ls| !ls.done()) {
                t[i] = best_t[i] * ls.step;
            }
        }
    };
    shrink_all(&mut t, &search, &best_t);
    while trial.trials < MAX_TRIALS && search.iter().flatten().any(|ls| !ls.done()) {
        match trial.run(&t) {
            Outcome::Clean => {
                best_t.clone_from(&t);
            }
            Outcome::Broke(blamed) => {
                // Only a leg that moved can be to blame; if the breach is
                // on one that did not, every leg that moved is.
                let moved: Vec<usize> = (0..nl).filter(|&i| t[i] != best_t[i]).collect();
                let mut blamed: Vec<usize> =
                    blamed.into_iter().filter(|i| moved.contains(i)).collect();
                if blamed.is_empty() {
                    blamed = moved;
                }
                for i in blamed {
                    if let Some(ls) = &mut search[i] {
                        ls.refine();
                    }
                    t[i] = best_t[i];
                }
                // Only the legs still searching move in the next trial.
                for i in 0..nl {
                    if search[i].is_some_and(|ls| ls.done()) {
                        t[i] = best_t[i];
                    }
                }
                if t == best_t {
                    shrink_all(&mut t, &search, &best_t);
                }
                continue;
            }
        }
        shrink_all(&mut t, &search, &best_t);
    }
    let Trial { mut counts, .. } = trial;
    confirm(fine, &free, best_t, &mut counts)
}

/// What one trial timing gave.
enum Outcome {
    Clean,
    /// The legs that broke a limit, or that the QP's infeasibility
    /// certificate implicates.
    Broke(Vec<usize>),
}

/// Solves and verifies trial timings, keeping the grid rows of the last one
/// for the next (they are where its limits bound).
struct Trial<'a, 'b, 'p> {
    setup: &'a Setup<'b>,
    counts: Counts,
    warm: Vec<GridRow>,
    trials: usize,
    /// The last plan that broke a limit, and why (for a refusal).
    last: Option<Plan>,
    reason: String,
    /// Total of the shortest clean timing so far, s.
    best: Option<f64>,
    progress: &'p mut dyn FnMut(PlanProgress),
}

impl Trial<'_, '_, '_> {
    fn run(&mut self, t: &[f64]) -> Outcome {
        self.trials += 1;
        let nl = self.setup.legs.len();
        let out = match evaluate_warm(self.setup, t, true, false, &mut self.counts, &mut self.warm)
        {
            Ok((plan, _)) if plan.report.violations.is_empty() => {
                let total: f64 = t.iter().sum();
                self.best = Some(self.best.map_or(total, |b| b.min(total)));
                Outcome::Clean
            }
            Ok((plan, _)) => {
                let mut bad: Vec<usize> = plan.report.violations.iter().map(|v| v.leg).collect();
                bad.dedup();
                self.reason = plan.report.violations[0].to_string();
                self.last = Some(plan);
                Outcome::Broke(bad)
            }
            Err(e) => {
                let bad = match &e {
                    SolveError::Infeasible { implicated, .. } if !implicated.is_empty() => {
                        implicated.clone()
                    }
                    _ => (0..nl).collect(),
                };
                self.reason = to_plan_error(self.setup, e).to_string();
                Outcome::Broke(bad)
            }
        };
        tracing::debug!(
            trial = self.trials,
            ?t,
            clean = matches!(out, Outcome::Clean),
            solves = self.counts.solves,
            "fast timing trial"
        );
        (self.progress)(PlanProgress {
            trials: self.trials,
            max_trials: MAX_TRIALS,
            best_total_s: self.best,
        });
        out
    }
}
