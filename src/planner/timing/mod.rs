//! Automatic time allocation: the shortest leg durations whose plan keeps
//! every limit on the verification grid.
//!
//! Two methods share the trapezoid estimate they start from and the final
//! confirmation on the configured grid:
//! - [`fast`] (the default): sequential convex programming, the QP
//!   linearised in the durations ([`step`]), each step checked by the QP
//!   itself: two to a dozen trial timings, a few QP solves each;
//! - [`search`] (`--timing search`): the reference search over ~50 trial
//!   timings, hundreds of QP solves, kept to compare against;
//! - `first` (`--timing first`): the fast method's first timing that keeps
//!   every limit, without its steps: a few QP solves, a plan 20–40 % slower
//!   to fly. The service answers an upload with it, then improves it.
//!
//! Either way the plan returned is the QP's for its durations, verified like
//! any fixed-timing plan: corridor, arm range and arm rate for every t by
//! the Bernstein rows, everything else on the 1 ms grid.

mod fast;
mod search;
mod step;

use super::error::PlanError;
use super::problem::Setup;
use super::rows::GridRow;
use super::verify;
use super::{
    evaluate, evaluate_warm, refusals, to_plan_error, Counts, Plan, PlanProgress, PlannerConfig,
};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::ControlFlow;
use std::str::FromStr;

/// How leg durations the mission leaves open are chosen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimingMethod {
    /// Sequential convex programming on the durations (the default): the
    /// QP linearised in them, minimising their total; a few trials.
    #[default]
    Fast,
    /// The reference search: ~50 trial timings, hundreds of QP solves.
    Search,
    /// The first timing that keeps every limit (the kinematic estimate,
    /// stretched until it does), no steps: a verified plan in a few solves.
    First,
}

impl fmt::Display for TimingMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TimingMethod::Fast => "fast",
            TimingMethod::Search => "search",
            TimingMethod::First => "first",
        })
    }
}

impl FromStr for TimingMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fast" => Ok(TimingMethod::Fast),
            "search" => Ok(TimingMethod::Search),
            "first" => Ok(TimingMethod::First),
            other => Err(format!(
                "unknown timing method {other:?} (expected fast, search or first)"
            )),
        }
    }
}

/// Durations for the legs that have none, by the configured method.
pub(crate) fn allocate(
    setup: &Setup,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
) -> Result<Plan, PlanError> {
    // Timed for the vehicle with the mass margin (thrust and motor speeds
    // for a heavier one), then reported for the vehicle itself.
    let mut heavier = setup.vehicle.clone();
    heavier.body.mass *= 1.0 + setup.cfg.mass_margin;
    let timed = Setup {
        vehicle: &heavier,
        start: setup.start,
        legs: setup.legs.clone(),
        cfg: setup.cfg,
        degree: setup.degree,
        quick: setup.quick,
    };
    let mut plan = match setup.cfg.timing {
        TimingMethod::Fast => fast::allocate(&timed, progress, fast::MAX_STEPS),
        TimingMethod::First => fast::allocate(&timed, progress, 0),
        TimingMethod::Search => search::allocate(&timed, progress),
    }?;
    if setup.cfg.mass_margin > 0.0 {
        let owner = segment_owners(setup);
        plan.report = verify::verify(
            setup,
            &plan.trajectory,
            &owner,
            setup.cfg.verify_step,
            false,
        )
        .report;
    }
    Ok(plan)
}

/// The leg each trajectory segment belongs to (a hold follows its leg).
fn segment_owners(setup: &Setup) -> Vec<usize> {
    setup
        .legs
        .iter()
        .enumerate()
        .flat_map(|(i, g)| std::iter::repeat_n(i, if g.hold > 0.0 { 2 } else { 1 }))
        .collect()
}

/// Verification grid of the trial timings, s (the result is confirmed on
/// the configured grid).
const TRIAL_STEP: f64 = 5e-3;

/// The configuration trial timings are solved and verified with: a coarser
/// grid (cheaper verification, fewer sampled rows), no QP export.
fn coarse_config(cfg: &PlannerConfig) -> PlannerConfig {
    PlannerConfig {
        verify_step: cfg.verify_step.max(TRIAL_STEP),
        export_qp: false,
        ..cfg.clone()
    }
}

/// The same problem with another configuration.
fn with_config<'a>(setup: &Setup<'a>, cfg: &'a PlannerConfig) -> Setup<'a> {
    Setup {
        vehicle: setup.vehicle,
        start: setup.start,
        legs: setup.legs.clone(),
        cfg,
        degree: setup.degree,
        quick: setup.quick,
    }
}

/// Rest-to-rest time over `d` with speed `v` and acceleration `a` (trapezoid).
fn trapezoid(d: f64, v: f64, a: f64) -> f64 {
    let d = d.abs();
    if d * a <= v * v {
        2.0 * (d / a).sqrt()
    } else {
        d / v + v / a
    }
}

/// Peak velocity (× d/T) and acceleration (× d/T²) of a smooth stop: a
/// degree-11 leg with derivatives 1..4 zero at one end (the plan's end, a
/// hold) reaches 1.47× its average speed at best, and held to 1.5× it
/// needs 4.96·d/T² (minimax over the polynomials with those end
/// conditions); at rest at both ends (a hold before and after) 1.77× and
/// 8.3·d/T². The trapezoid ignores that: the legs into the paper mission's
/// and long_corridors' final rest, and around the latter's hold, needed
/// 1.08–1.58× its estimate, so their first trials had no solution
/// (long_corridors: three in a row, 10 of its 23 solves before the first
/// plan that kept every limit).
const REST_ONE_END: (f64, f64) = (1.5, 5.0);
const REST_BOTH_ENDS: (f64, f64) = (1.8, 8.3);

/// Each leg's given duration, or a kinematic estimate: the slowest axis
/// flown rest to rest at the velocity and acceleration bounds (never below
/// 1.2× the average-speed bound), and with `smooth_stops`, for a leg that
/// comes to rest or starts from it (the end, holds), the time its smooth
/// stop needs (the reference search keeps the estimate it was measured
/// with).
fn initial(setup: &Setup, smooth_stops: bool) -> Vec<f64> {
    let lim = &setup.vehicle.limits;
    let nl = setup.legs.len();
    setup
        .legs
        .iter()
        .enumerate()
        .map(|(i, g)| {
            g.duration.unwrap_or_else(|| {
                let delta = g.to - g.from;
                let stops = smooth_stops && (i + 1 == nl || g.hold > 0.0);
                let starts = smooth_stops && i > 0 && setup.legs[i - 1].hold > 0.0;
                let rest = match (stops, starts) {
                    (true, true) => Some(REST_BOTH_ENDS),
                    (true, false) | (false, true) => Some(REST_ONE_END),
                    (false, false) => None,
                };
                let t = (0..3)
                    .map(|a| {
                        let v = g
                            .speed
                            .map_or(lim.velocity_max[a], |s| s.min(lim.velocity_max[a]));
                        let d = delta[a].abs();
                        let acc = lim.acceleration_max[a];
                        let smooth =
                            rest.map_or(0.0, |(rv, ra)| (rv * d / v).max((ra * d / acc).sqrt()));
                        trapezoid(d, v, acc).max(smooth)
                    })
                    .fold(0.0f64, f64::max);
                let along = match (rest, g.speed) {
                    (Some((rv, _)), Some(s)) => rv * delta.norm() / s,
                    _ => 0.0,
                };
                let avg = (0..3)
                    .map(|a| delta[a].abs() / lim.velocity_max[a])
                    .fold(0.0f64, f64::max);
                t.max(along).max(1.2 * avg).max(0.2)
            })
        })
        .collect()
}

/// The trial grid's durations on the configured grid: the trial's own
/// plan `tried` when it keeps every limit there too (its QP already holds
/// the corridor and the arm for every t; only its grid rows were on the
/// coarser grid), else the QP solved again on that grid, starting from the
/// grid rows `warm` (the last trial's, at the same normalised times), with
/// a leg that now breaks a limit between the coarse points stretched a
/// little.
fn confirm(
    fine: &Setup,
    free: &[bool],
    mut t: Vec<f64>,
    tried: Option<Plan>,
    counts: &mut Counts,
    warm: &mut Vec<GridRow>,
) -> Result<Plan, PlanError> {
    if let Some(mut p) = tried.filter(|_| !fine.cfg.export_qp) {
        let owner = segment_owners(fine);
        p.report = verify::verify(fine, &p.trajectory, &owner, fine.cfg.verify_step, false).report;
        if p.report.violations.is_empty() {
            p.stats.qp_solves = counts.solves;
            p.stats.solve_time_ms = counts.solve_ms;
            return Ok(p);
        }
    }
    let mut reason = String::new();
    for _ in 0..8 {
        match evaluate_warm(fine, &t, true, false, counts, warm) {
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

/// No timing kept every limit: with `ignore_dynamics` the last plan tried
/// is still returned (on the configured grid, its breaches reported) when
/// it breaks dynamic limits only; otherwise the refusal names `reason`.
fn give_up(
    fine: &Setup,
    last: Option<Plan>,
    counts: &mut Counts,
    trials: usize,
    reason: String,
) -> Result<Plan, PlanError> {
    let last = last.and_then(|p| {
        let t: Vec<f64> = p.legs.iter().map(|l| l.t_end - l.t_start).collect();
        evaluate(fine, &t, true, false, counts).ok().map(|(p, _)| p)
    });
    match last {
        Some(mut p) if refusals(fine, &p.report).is_empty() => {
            p.stats.qp_solves = counts.solves;
            p.stats.solve_time_ms = counts.solve_ms;
            Ok(p)
        }
        _ => Err(PlanError::TimingNotFound {
            iterations: trials,
            last: reason,
        }),
    }
}
