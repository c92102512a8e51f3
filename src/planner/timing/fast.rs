//! The fast time allocation (`--timing fast`): a line search per leg, legs of
//! one colour at a time, sharing each trial solve.
//!
//! The reference search shrinks one leg per trial, so its trials grow with
//! the number of legs. Here the legs are coloured alternately (even, odd)
//! and the colours take turns, one trial shrinking every leg of one colour at once, each by its own
//! step. The binding limits are the QP's own velocity and acceleration
//! rows, and a leg's breach comes from itself or from a neighbour shrinking
//! next to it; with every other leg held, a breach names its culprit: the
//! leg itself if it moved, else its two moving neighbours. Only those go
//! back and halve their step (in log); the others keep theirs. A leg is
//! done when its step is above `FINEST_STEP`. Two sweeps (the second with
//! small steps, for legs whose neighbours moved after them).
//!
//! The start is the kinematic estimate, with only the legs a trial blames
//! stretched until one timing keeps every limit (stretching all of them
//! left the others far from their bound). Each trial starts from the
//! previous trial's grid rows, so its "solve, check, add" rounds do not
//! rediscover them one round at a time. The result is confirmed on the
//! configured grid like the search's.

use super::{coarse_config, confirm, give_up, initial, with_config};
use crate::planner::error::PlanError;
use crate::planner::problem::Setup;
use crate::planner::qp::SolveError;
use crate::planner::rows::GridRow;
use crate::planner::{evaluate_warm, to_plan_error, Counts, Plan, PlanProgress};

/// Most trial timings before the best one found is taken.
const MAX_TRIALS: usize = 40;
/// Trials that stretch the blamed legs before giving up on finding one
/// timing that keeps every limit.
const MAX_GROWTH: usize = 16;
/// Stretch of a blamed leg while no timing has kept every limit.
const GROW: f64 = 1.15;
/// First shrink tried on each leg, per sweep.
const SWEEP_STEPS: [f64; 2] = [0.9, 0.96];
/// A leg is done when its shrink step is this close to 1.
const FINEST_STEP: f64 = 0.985;
/// Colours: legs i and i + COLOURS move in the same trials.
const COLOURS: usize = 2;

pub(crate) fn allocate(
    fine: &Setup,
    progress: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    let coarse_cfg = coarse_config(fine.cfg);
    let mut setup = with_config(fine, &coarse_cfg);
    setup.quick = true;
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

    // A timing that keeps every limit: the estimate, its blamed legs
    // stretched (and their neighbours, which the breach may come from).
    let mut t = initial(&setup);
    let everyone: Vec<usize> = (0..nl).filter(|&i| free[i]).collect();
    let mut best_t = loop {
        match trial.run(&t) {
            Outcome::Clean => break Some(t.clone()),
            _ if trial.trials >= MAX_GROWTH => break None,
            Outcome::Broke(blamed) => {
                let mut grow = culprits(&blamed, &everyone);
                if grow.is_empty() {
                    grow.clone_from(&everyone);
                }
                for i in grow {
                    t[i] *= GROW;
                }
            }
        }
    };
    let Some(mut best_t) = best_t.take() else {
        let Trial {
            mut counts,
            last,
            trials,
            reason,
            ..
        } = trial;
        return give_up(fine, last, &mut counts, trials, reason);
    };

    'sweeps: for first in SWEEP_STEPS {
        let mut step: Vec<f64> = vec![first; nl];
        // The colours take turns, one trial each, so that neither runs
        // ahead and leaves the other pinned by its short legs.
        for colour in (0..COLOURS).cycle() {
            let searching = |i: usize| free[i] && step[i] < FINEST_STEP;
            if !(0..nl).any(searching) {
                break;
            }
            let movers: Vec<usize> = (colour..nl)
                .step_by(COLOURS)
                .filter(|&i| searching(i))
                .collect();
            if movers.is_empty() {
                continue;
            }
            if trial.trials >= MAX_TRIALS {
                break 'sweeps;
            }
            let mut t = best_t.clone();
            for &i in &movers {
                t[i] *= step[i];
            }
            match trial.run(&t) {
                Outcome::Clean => best_t = t,
                Outcome::Broke(blamed) => {
                    let mut back = culprits(&blamed, &movers);
                    if back.is_empty() {
                        back = movers;
                    }
                    for i in back {
                        step[i] = step[i].sqrt();
                    }
                }
            }
        }
    }
    let Trial { mut counts, .. } = trial;
    confirm(fine, &free, best_t, &mut counts)
}

/// The moving legs a breach on `blamed` legs comes from: a blamed leg that
/// moved, else the moving neighbours of one that did not.
fn culprits(blamed: &[usize], movers: &[usize]) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::new();
    for &j in blamed {
        if movers.contains(&j) {
            out.push(j);
        } else {
            out.extend(
                [j.wrapping_sub(1), j + 1]
                    .into_iter()
                    .filter(|k| movers.contains(k)),
            );
        }
    }
    out.sort_unstable();
    out.dedup();
    out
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
                    // The certificate's heaviest row names the leg to slow.
                    SolveError::Infeasible { leg: Some(l), .. } => vec![*l],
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
            solve_ms = self.counts.solve_ms,
            why = %self.reason,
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
