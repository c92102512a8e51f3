//! The fast time allocation (the default): sequential convex programming on
//! the durations, a handful of QP solves instead of hundreds.
//!
//! 1. A first timing that keeps every limit: the kinematic estimate,
//!    stretched as a whole until its plan does (usually at once).
//! 2. Steps ([`step::propose`]): the QP linearised in the durations about
//!    the last plan that kept every limit, with the durations as variables
//!    and their total minimised within a trust region. Every bound the QP
//!    has (velocity, acceleration, arm rate, corridor, arm range) stays a
//!    hard row in the step; only the continuity equalities are linearised.
//!    Tilt, thrust and motor speeds, which it has no rows for, cap how far
//!    each leg shortens: as far as time-scaling says the base plan's leg
//!    keeps them.
//! 3. Each proposal is checked by the QP itself at those durations and the
//!    verification grid (tilt, thrust, motors): kept when it breaks
//!    nothing (the region then grows), else the region halves.
//!
//! It stops when a step gains less than `STOP_GAIN` of the total, after
//! `MAX_MISSES` proposals in a row that broke a limit, or sooner when a
//! missed proposal broke limits on the same legs as the one before. The
//! result is confirmed on the configured grid: the last trial's plan when
//! it keeps every limit there too, else the QP solved again there (as the
//! search always does).

use super::step::{self, Base};
use super::{coarse_config, confirm, give_up, initial, with_config};
use crate::planner::error::PlanError;
use crate::planner::problem::Setup;
use crate::planner::qp::SolveError;
use crate::planner::rows::GridRow;
use crate::planner::{evaluate_warm, to_plan_error, Counts, Plan, PlanProgress};
use std::ops::ControlFlow;

/// Whole-timing stretches tried before giving up on a first clean plan.
const MAX_GROWTH: usize = 12;
/// Stretch of the legs a breach names (and their neighbours), and of the
/// others, while no plan keeps every limit.
const GROW: f64 = 1.25;
const GROW_OTHERS: f64 = 1.05;
/// Trust region of the first step, and its bounds (relative to each leg).
/// As wide as any later step's: the first estimate is 10–20 % long, and
/// from 0.2 the paper mission needed two steps to close that (with 0.3 its
/// first lands inside its region and ends the timing: 11 → 8 solves).
const FIRST_RADIUS: f64 = 0.3;
const MAX_RADIUS: f64 = 0.3;
const MIN_RADIUS: f64 = 0.01;
/// A step that gains less than this fraction of the total ends the search.
const STOP_GAIN: f64 = 2e-3;
/// Most proposals checked (0: the first clean timing is the answer).
pub(super) const MAX_STEPS: usize = 12;
/// Proposals in a row that break a limit before the search ends: the
/// linear model no longer sees what binds (motor speeds under the arm's
/// torque, say). Two stopped the bench's paper legs at 15.07 s (search
/// 14.55 s); three reach 14.42 s, at 63 solves instead of 27. A second
/// miss on the same legs as the first ends it sooner (`repeats`).
const MAX_MISSES: usize = 3;

pub(crate) fn allocate(
    fine: &Setup,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
    max_steps: usize,
) -> Result<Plan, PlanError> {
    let coarse_cfg = coarse_config(fine.cfg);
    let mut setup = with_config(fine, &coarse_cfg);
    setup.quick = true;
    let free: Vec<bool> = setup.legs.iter().map(|g| g.duration.is_none()).collect();
    let nl = free.len();
    let mut trial = Trial {
        setup: &setup,
        counts: Counts::default(),
        warm: Vec::new(),
        trials: 0,
        last: None,
        reason: String::from("no solution tried"),
        best: None,
        numerical: false,
        blamed: Vec::new(),
        dynamic: Vec::new(),
        progress,
        stopped: false,
    };

    let mut t = initial(&setup, true);
    let (mut base_t, mut base_plan) = loop {
        if let Some(p) = trial.run(&t) {
            break (t, p);
        }
        if trial.stopped {
            return Err(PlanError::Cancelled);
        }
        if trial.trials >= MAX_GROWTH || !free.iter().any(|f| *f) {
            let Trial {
                mut counts,
                last,
                trials,
                reason,
                ..
            } = trial;
            return give_up(fine, last, &mut counts, trials, reason);
        }
        // Stretch the legs the breach names and their neighbours (all of
        // them when it names none): stretching every leg for one leg's
        // breach leaves the rest far from their limits.
        let grow = if trial.blamed.is_empty() {
            vec![true; nl]
        } else {
            with_neighbours(&trial.blamed, nl)
        };
        for ((ti, f), g) in t.iter_mut().zip(&free).zip(&grow) {
            if *f {
                *ti *= if *g { GROW } else { GROW_OTHERS };
            }
        }
    };
    let mut base_warm = trial.warm.clone();
    let mut base_dynamic = trial.dynamic.clone();

    // One trust region per leg: a leg whose proposal broke a limit the
    // linearisation does not see (thrust, motor speeds) moves less next
    // time, while the others keep theirs. With one region for all, at 100
    // legs the same leg broke thrust in every other trial and held every
    // leg back with it.
    let mut radius = vec![FIRST_RADIUS; nl];
    let mut misses = 0;
    // The legs the last missed proposal broke a limit on (sorted).
    let mut last_miss: Option<Vec<usize>> = None;
    for _ in 0..max_steps {
        if trial.stopped {
            return Err(PlanError::Cancelled);
        }
        let x = control_vector(&setup, &base_plan);
        let base = Base {
            durations: &base_t,
            x: &x,
            warm: &base_warm,
            dynamic: &base_dynamic,
        };
        let Some(step::Proposal {
            durations: cand,
            binding,
            interior,
        }) = step::propose(&setup, &base, &free, &radius, &mut trial.counts)
        else {
            radius.iter_mut().for_each(|r| *r *= 0.5);
            if largest(&radius, &free) < MIN_RADIUS {
                break;
            }
            continue;
        };
        let (before, after) = (base_t.iter().sum::<f64>(), cand.iter().sum::<f64>());
        if before - after < STOP_GAIN * before {
            break;
        }
        // The QP at the proposal starts from the rows that bind the step's
        // curve, and the base's.
        trial.warm.clone_from(&base_warm);
        trial.warm.extend(binding);
        let mut outcome = trial.run(&cand);
        let mut broke = trial.blamed.clone();
        let mut cand = cand;
        let proposed = cand.clone();
        if outcome.is_none() && trial.numerical {
            // The QP at the proposal did not settle in a trial's
            // iterations: at 100–200 legs that is a proposal just past
            // feasible somewhere, and the same durations from the base's
            // rows alone failed the same way every time (200 legs: three
            // such misses in a row ended the timing at 250.7 s). Half the
            // step instead, from the base's rows.
            cand = cand
                .iter()
                .zip(&base_t)
                .map(|(c, b)| 0.5 * (c + b))
                .collect();
            trial.warm.clone_from(&base_warm);
            outcome = trial.run(&cand);
            broke.extend(&trial.blamed);
        }
        let near = with_neighbours(&trial.blamed, nl);
        if outcome.is_none() && !trial.blamed.is_empty() {
            // Repair: the legs the breach names, and their neighbours (a
            // leg's curve depends on theirs), go back to the base; the
            // rest of the step stands.
            let repaired: Vec<f64> = cand
                .iter()
                .zip(&base_t)
                .zip(&near)
                .map(|((c, b), n)| if *n { *b } else { *c })
                .collect();
            let gain = before - repaired.iter().sum::<f64>();
            if gain >= STOP_GAIN * before {
                trial.warm.clone_from(&base_warm);
                outcome = trial.run(&repaired);
                broke.extend(&trial.blamed);
                cand = repaired;
            }
        }
        match outcome {
            Some(p) => {
                misses = 0;
                last_miss = None;
                // The step as proposed, inside its region on every leg:
                // the linearised optimum, kept. What another step could
                // gain is the linearisation's error, second order (the
                // paper's third step gained 0.1 % for 8 of its 45 ms).
                let settled = interior && cand == proposed;
                base_t = cand;
                base_plan = p;
                base_warm.clone_from(&trial.warm);
                base_dynamic.clone_from(&trial.dynamic);
                // The legs the repair held back shrink their region; the
                // rest, whose step stood, grow theirs.
                for (r, n) in radius.iter_mut().zip(&near) {
                    *r = if *n {
                        0.5 * *r
                    } else {
                        (*r * 1.5).min(MAX_RADIUS)
                    };
                }
                if settled {
                    break;
                }
            }
            None => {
                misses += 1;
                broke.sort_unstable();
                broke.dedup();
                tracing::debug!(?broke, "fast timing miss");
                if misses >= MAX_MISSES || repeats(last_miss.as_deref(), &broke) {
                    break;
                }
                last_miss = Some(broke);
                // The linearisation was too optimistic: half that step.
                let moved = cand
                    .iter()
                    .zip(&base_t)
                    .map(|(c, b)| (c / b - 1.0).abs())
                    .fold(0.0f64, f64::max);
                if near.iter().any(|n| *n) {
                    for (r, n) in radius.iter_mut().zip(&near) {
                        if *n {
                            *r *= 0.5;
                        }
                    }
                } else {
                    radius.iter_mut().for_each(|r| *r = 0.5 * moved.min(*r));
                }
                if largest(&radius, &free) < MIN_RADIUS {
                    break;
                }
            }
        }
    }
    let Trial {
        mut counts,
        stopped,
        ..
    } = trial;
    if stopped {
        return Err(PlanError::Cancelled);
    }
    confirm(
        fine,
        &free,
        base_t,
        Some(base_plan),
        &mut counts,
        &mut base_warm,
    )
}

/// A missed proposal broke limits on no leg the one before it did not
/// (`broke` and `last` sorted): the regions shrunk after that miss did not
/// change what breaks, and the next steps repeat it. At 100 legs the last
/// three proposals each broke limits on the same legs (52, 72, 81, 86, 88,
/// 98, 99; motor speeds first), 10 solves each for nothing. Ending at the
/// second miss saves 10 of its 64 solves (50 and 200 legs: 11 and 10; the
/// 15 % heavier vehicle's paper and long_corridors: 5 and 4), with the same
/// durations. The one plan it changes of the 23 measured (both mission
/// files on every vehicle in `mission/perturbed`, the zig-zags): the paper
/// mission on the vehicle with a 10 % lower thrust coefficient, whose third
/// miss was followed by a step that gained 1 % (17.246 s instead of
/// 17.075 s, in 48 solves instead of 59; the search's 17.951 s).
fn repeats(last: Option<&[usize]>, broke: &[usize]) -> bool {
    last.is_some_and(|l| broke.iter().all(|b| l.binary_search(b).is_ok()))
}

/// Of `nl` legs, the ones in `legs` and their neighbours: a leg's curve
/// depends on theirs.
fn with_neighbours(legs: &[usize], nl: usize) -> Vec<bool> {
    let mut out = vec![false; nl];
    for &j in legs {
        out[j.saturating_sub(1)..=(j + 1).min(nl - 1)].fill(true);
    }
    out
}

/// The largest trust region of the legs the mission leaves open.
fn largest(radius: &[f64], free: &[bool]) -> f64 {
    radius
        .iter()
        .zip(free)
        .filter(|(_, f)| **f)
        .fold(0.0, |m, (r, _)| m.max(*r))
}

/// The plan's control points in the QP's variable order (hold segments,
/// which follow their leg's, are not variables).
fn control_vector(setup: &Setup, plan: &Plan) -> Vec<f64> {
    let np1 = setup.np1();
    let mut x = vec![0.0; setup.n_vars()];
    let mut seg = plan.trajectory.segments.iter();
    for (i, g) in setup.legs.iter().enumerate() {
        let s = seg.next().expect("a segment per leg");
        for (d, c) in s.control.iter().enumerate() {
            x[setup.var(i, d, 0)..][..np1].copy_from_slice(c);
        }
        if g.hold > 0.0 {
            seg.next();
        }
    }
    x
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
    /// The last trial failed numerically (not for a limit).
    numerical: bool,
    /// The legs the last trial's breaches (or its QP's infeasibility
    /// certificate) name.
    blamed: Vec<usize>,
    /// Per leg, the last clean plan's slow-down factor of its tilt, thrust
    /// and motor speeds.
    dynamic: Vec<f64>,
    progress: &'p mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
    /// The caller stopped the timing: no trial is solved any more.
    stopped: bool,
}

impl Trial<'_, '_, '_> {
    /// The plan for `t` if it keeps every limit.
    fn run(&mut self, t: &[f64]) -> Option<Plan> {
        if self.stopped {
            return None;
        }
        self.trials += 1;
        self.numerical = false;
        self.blamed.clear();
        let out = match evaluate_warm(self.setup, t, true, true, &mut self.counts, &mut self.warm) {
            Ok((plan, factors)) if plan.report.violations.is_empty() => {
                self.dynamic = factors.dynamic;
                let total: f64 = t.iter().sum();
                self.best = Some(self.best.map_or(total, |b| b.min(total)));
                Some(plan)
            }
            Ok((plan, _)) => {
                self.reason = plan.report.violations[0].to_string();
                self.blamed = plan.report.violations.iter().map(|v| v.leg).collect();
                self.last = Some(plan);
                None
            }
            Err(e) => {
                self.numerical = matches!(e, SolveError::Numerical { .. });
                if let SolveError::Infeasible {
                    leg, implicated, ..
                } = &e
                {
                    self.blamed.extend(leg.iter().chain(implicated));
                }
                self.reason = to_plan_error(self.setup, e).to_string();
                None
            }
        };
        tracing::debug!(
            trial = self.trials,
            ?t,
            clean = out.is_some(),
            solves = self.counts.solves,
            solve_ms = self.counts.solve_ms,
            why = %self.reason,
            "fast timing trial"
        );
        self.stopped = (self.progress)(PlanProgress {
            trials: self.trials,
            max_trials: MAX_GROWTH + MAX_STEPS,
            best_total_s: self.best,
        })
        .is_break();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::problem::validate;
    use crate::planner::{PlannerConfig, StartState};
    use morphlink_vehicle::Vehicle;

    /// The paper mission as the fast timing solves its trials.
    fn paper_setup<'a>(v: &'a Vehicle, cfg: &'a PlannerConfig) -> Setup<'a> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/paper_corridor.plan");
        let m = crate::cmd::plan::load_mission(std::path::Path::new(path), v).unwrap();
        let start = StartState::hover(m.start, v.arm.nominal);
        let mut setup = validate(v, &start, &m.legs, cfg).unwrap();
        setup.quick = true;
        setup
    }

    /// One step from the plan at durations `t` (which keeps every limit).
    fn step_with(
        setup: &Setup,
        t: &[f64],
        radius: f64,
        dynamic: &[f64],
        counts: &mut Counts,
    ) -> step::Proposal {
        let mut warm = Vec::new();
        let (plan, _) = evaluate_warm(setup, t, true, false, counts, &mut warm).unwrap();
        assert!(plan.report.violations.is_empty(), "{t:?}");
        let x = control_vector(setup, &plan);
        let base = Base {
            durations: t,
            x: &x,
            warm: &warm,
            dynamic,
        };
        let free = vec![true; t.len()];
        let radius = vec![radius; t.len()];
        step::propose(setup, &base, &free, &radius, counts).expect("a step")
    }

    /// A miss repeats the last when it broke nothing on a leg the last did
    /// not; one new leg, or no miss before it, and the steps go on.
    #[test]
    fn a_miss_on_the_same_legs_as_the_last_repeats_it() {
        assert!(repeats(Some(&[52, 70, 72, 81]), &[52, 72, 81]));
        assert!(repeats(Some(&[52, 72]), &[52, 72]));
        assert!(!repeats(Some(&[52, 72]), &[52, 72, 89]));
        assert!(!repeats(Some(&[52, 72]), &[3]));
        assert!(!repeats(None, &[52]));
        // A miss that names no leg (its QPs did not settle) breaks nothing
        // new: after any miss it repeats it.
        assert!(repeats(Some(&[]), &[]));
        assert!(repeats(Some(&[52]), &[]));
    }

    /// A leg whose tilt, thrust or motor speeds are at their limit in the
    /// base plan is not shortened (the step has no rows for them); one that
    /// uses half their range is shortened to no less than √½ of its duration.
    #[test]
    fn a_step_shortens_a_leg_no_further_than_its_dynamic_factor_allows() {
        let v = Vehicle::paper();
        let cfg = coarse_config(&PlannerConfig::default());
        let setup = paper_setup(&v, &cfg);
        let mut counts = Counts::default();
        let t: Vec<f64> = initial(&setup, true).iter().map(|t| 1.2 * t).collect();
        let free = step_with(&setup, &t, MAX_RADIUS, &[], &mut counts);
        assert!(
            free.durations[1] < 0.8 * t[1] && free.durations[3] < 0.8 * t[3],
            "{:?} from {t:?}",
            free.durations
        );
        let dynamic = [0.0, 1.0, 0.0, 0.5f64.sqrt(), 0.0];
        let held = step_with(&setup, &t, MAX_RADIUS, &dynamic, &mut counts);
        assert!(held.durations[1] >= t[1] - 1e-9, "{:?}", held.durations);
        assert!(
            held.durations[3] >= 0.5f64.sqrt() * t[3] - 1e-9,
            "{:?}",
            held.durations
        );
        assert!(!held.interior);
    }

    /// What ends the steps early rests on: a step inside its trust region
    /// on every leg is the linearised problem's optimum, and one more step
    /// from its durations gains less than `STOP_GAIN`; a step whose region
    /// binds is not interior.
    #[test]
    fn a_step_inside_its_region_leaves_nothing_for_the_next() {
        let v = Vehicle::paper();
        let cfg = coarse_config(&PlannerConfig::default());
        let setup = paper_setup(&v, &cfg);
        let mut counts = Counts::default();
        let step_from =
            |t: &[f64], radius: f64, counts: &mut Counts| step_with(&setup, t, radius, &[], counts);
        // From a timing well above the shortest, a small region binds.
        let slow: Vec<f64> = initial(&setup, true).iter().map(|t| 1.1 * t).collect();
        let bound = step_from(&slow, 0.02, &mut counts);
        assert!(!bound.interior);
        let total = |t: &[f64]| t.iter().sum::<f64>();
        assert!(total(&bound.durations) < 0.99 * total(&slow));
        // Steps from there until one is interior; the next gains < STOP_GAIN.
        let mut t = slow;
        let mut settled = None;
        for _ in 0..6 {
            let p = step_from(&t, MAX_RADIUS, &mut counts);
            if p.interior {
                settled = Some(p.durations);
                break;
            }
            t = p.durations;
        }
        let settled = settled.expect("an interior step within six");
        let next = step_from(&settled, MAX_RADIUS, &mut counts);
        let gain = 1.0 - total(&next.durations) / total(&settled);
        assert!(gain < STOP_GAIN, "the next step gains {gain}");
    }
}
