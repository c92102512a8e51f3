//! One step of the fast time allocation: the planning QP linearised in the
//! leg durations about a plan that keeps every limit, with the durations as
//! variables, their total minimised within a trust region.
//!
//! Control points are on normalised time, so a bound on a derivative of
//! order m is a row aᵀc ≤ β·T^m: exact in T for velocity and the arm rate
//! (m = 1), and for acceleration (m = 2) the tangent at the base, which lies
//! below T² — the step keeps those bounds for the durations it proposes.
//! The equalities are m·Σ_seg T_seg^(−k)·(Δᵏc)_seg = m·value (continuity,
//! start state, rest): bilinear in c and T, linearised at the base plan.
//! That is the only approximation, so the step is checked by solving the
//! QP itself at the durations it proposes (`fast`), and the region shrinks
//! when it was too optimistic.

use crate::planner::cost::hessian;
use crate::planner::eliminate::csc_from_triplets;
use crate::planner::eliminate::Elimination;
use crate::planner::error::Limit;
use crate::planner::problem::Setup;
use crate::planner::rows::{candidates, equalities_with_orders, grid_row, GridRow, Ineq, Row};
use crate::planner::solver::{clarabel_solve, to_csc};
use crate::planner::Counts;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT};
use std::time::Instant;

/// Samples per leg (and channel) of the velocity and acceleration rows the
/// step imposes besides the base plan's own grid rows. 24, not 48: the
/// paper's step has 753–922 rows instead of 1,017–1,313 and solves in 4
/// instead of 7 ms, for one or two more trial solves and plans as short or
/// shorter; 12–16 let proposals break the bounds between samples (paper
/// 45–52 solves instead of 13–15).
const SAMPLES: usize = 24;
/// A sampled row enters the step when the base plan already uses this
/// fraction of its bound there: elsewhere a step within the trust region
/// cannot reach it.
const SAMPLE_NEAR: f64 = 0.4;
/// Weight of the base-relative snap cost against the total duration (s):
/// only a tie-break among equally short timings, keeping the step's curve
/// smooth.
const SNAP_WEIGHT: f64 = 1e-3;
/// Fraction of each velocity, acceleration and arm-rate bound the step
/// keeps in reserve (see `propose`).
const BACKOFF: f64 = 5e-3;
/// Rows of the first leg this close to the start (s) stay out of the step.
const START_WINDOW: f64 = 0.015;
/// A row on pinned points alone counts as broken below −this (relative).
const PINNED_TOL: f64 = 1e-10;
/// No leg is proposed shorter than this, s.
const MIN_DURATION: f64 = 0.05;

/// The base the step is linearised at: a plan keeping every limit.
pub(crate) struct Base<'a> {
    pub durations: &'a [f64],
    /// The plan's control points, in the QP's variable order.
    pub x: &'a [f64],
    /// The grid rows its QP ended with.
    pub warm: &'a [GridRow],
    /// Per leg, the slow-down factor of its tilt, thrust and motor speeds
    /// (`verify::Factors::dynamic`; empty: not known).
    pub dynamic: &'a [f64],
}

/// Reserve on the shortening a leg's tilt, thrust and motor speeds allow.
const DYNAMIC_RESERVE: f64 = 5e-3;

/// Power of its leg's duration in a bound row's right-hand side.
fn time_power(limit: Limit) -> i32 {
    match limit {
        Limit::Velocity | Limit::ArmRate => 1,
        Limit::Acceleration => 2,
        _ => 0,
    }
}

/// What a step proposes: the durations, and the grid rows that bind its
/// curve (where the QP at those durations will bind too: its first rows).
pub(crate) struct Proposal {
    pub durations: Vec<f64>,
    pub binding: Vec<GridRow>,
    /// No free leg's duration is on its trust region's bound: the step
    /// found the linearised problem's own optimum, so a next step from its
    /// durations gains only what the linearisation got wrong.
    pub interior: bool,
}

/// A duration within this fraction of its trust region's bound is on it.
const ON_BOUND: f64 = 1e-3;

/// A sampled row binds the step's curve within this fraction of its bound.
const BINDING_NEAR: f64 = 0.02;

/// Durations within `radius` (relative, per leg) of the base's, as short in total as
/// the linearised QP allows; `None` when the step's QP has no solution.
pub(crate) fn propose(
    setup: &Setup,
    base: &Base,
    free: &[bool],
    radius: &[f64],
    counts: &mut Counts,
) -> Option<Proposal> {
    // Without the reserve when it leaves no solution: a start state on a
    // bound (a re-plan at cruise speed) pins rows the reserve cannot meet.
    propose_with(setup, base, free, radius, BACKOFF, counts)
        .or_else(|| propose_with(setup, base, free, radius, 0.0, counts))
}

fn propose_with(
    setup: &Setup,
    base: &Base,
    free: &[bool],
    radius: &[f64],
    backoff: f64,
    counts: &mut Counts,
) -> Option<Proposal> {
    let nv = setup.n_vars();
    let nl = setup.legs.len();
    let tb = base.durations;
    let seg_of = |var: usize| var / (4 * setup.np1());
    // Every row of the step, in order: equalities, bounds, trust region.
    let mut b: Vec<Row> = Vec::new();
    let push_row = |entries: &[(usize, f64)], rhs: f64, b: &mut Vec<Row>| {
        b.push(Row {
            entries: entries.iter().copied().filter(|e| e.1 != 0.0).collect(),
            rhs,
        });
    };

    // Equalities, linearised in T at the base: the derivative of row
    // Σ a_j c_j (a_j ∝ T_seg^(−k)) in T_seg is −k/T_seg · Σ_seg a_j c_j.
    let mut n_eq = 0;
    for (row, k) in equalities_with_orders(setup, tb) {
        let mut entries = row.entries.clone();
        let mut rhs = row.rhs;
        if k > 0 {
            let mut d = vec![0.0; nl];
            for &(j, a) in &row.entries {
                d[seg_of(j)] += a * base.x[j];
            }
            for (seg, dv) in d.into_iter().enumerate() {
                if dv != 0.0 {
                    let dv = -(k as f64) / tb[seg] * dv;
                    entries.push((nv + seg, dv));
                    rhs += dv * tb[seg];
                }
            }
        }
        push_row(&entries, rhs, &mut b);
        n_eq += 1;
    }
    for i in (0..nl).filter(|&i| !free[i]) {
        push_row(&[(nv + i, 1.0)], tb[i], &mut b);
        n_eq += 1;
    }

    // Bounds: aᵀc ≤ β·(T/T̄)^m, linearised: aᵀc − m·β/T̄·T ≤ (1 − m)·β.
    let mut rows: Vec<Ineq> = candidates(setup, tb);
    // Each grid row with where it samples (to hand on as a first row).
    let mut tags: Vec<Option<GridRow>> = vec![None; rows.len()];
    // Within a few grid steps of the start the curve is the start state's
    // (position to jerk pinned): no step moves rows there, and linearised
    // in T they only distort the first leg's duration (a re-plan that
    // starts on a velocity bound proposed a longer timing than its base).
    let pinned = |leg: usize, s: f64| leg == 0 && s * tb[0] < START_WINDOW;
    for w in base.warm {
        if pinned(w.leg, w.s) {
            continue;
        }
        if let Some(r) = grid_row(setup, tb, w.leg, w.channel, w.s, w.sign) {
            rows.push(r);
            tags.push(Some(*w));
        }
    }
    for (i, g) in setup.legs.iter().enumerate() {
        let channels = 0..if g.speed.is_some() { 7 } else { 6 };
        for channel in channels {
            for j in 0..=SAMPLES {
                let s = j as f64 / SAMPLES as f64;
                if pinned(i, s) {
                    continue;
                }
                // One row for both signs: the bound is the same, the
                // coefficients change sign.
                let Some(up) = grid_row(setup, tb, i, channel, s, 1.0) else {
                    continue;
                };
                let value = up.row.value(base.x);
                let near = SAMPLE_NEAR * up.row.rhs;
                let down = (-value >= near).then(|| Ineq {
                    row: Row {
                        entries: up.row.entries.iter().map(|&(k, a)| (k, -a)).collect(),
                        rhs: up.row.rhs,
                    },
                    ..up.clone()
                });
                for (r, sign) in [((value >= near).then_some(up), 1.0), (down, -1.0)] {
                    if let Some(r) = r {
                        rows.push(r);
                        tags.push(Some(GridRow {
                            leg: i,
                            channel,
                            s,
                            sign,
                        }));
                    }
                }
            }
        }
    }
    // Backed off from the bound: a proposal on the linearised boundary
    // leaves the QP at its durations barely feasible (or barely not), which
    // the interior-point solver settles slowly or not within a trial's
    // iterations. One β for the row and for its slack below.
    let beta = |r: &Ineq| r.row.rhs * (1.0 - backoff);
    let first_bound = b.len();
    for r in &rows {
        let m = time_power(r.limit);
        let mut entries = r.row.entries.clone();
        let mut rhs = r.row.rhs;
        if m > 0 {
            let beta = beta(r);
            entries.push((nv + r.leg, -(m as f64) * beta / tb[r.leg]));
            rhs = (1 - m) as f64 * beta;
        }
        push_row(&entries, rhs, &mut b);
    }
    // The trust region, for the legs the mission leaves open.
    // The step has no rows for tilt, thrust and motor speeds: a leg is
    // shortened no further than time-scaling says they allow (the base
    // plan's factor for them; they grow as 1/T² when a leg is only sped
    // up). Without it, at 100 legs, one leg at its motor speeds broke
    // every other proposal.
    let dynamic = |i: usize| {
        base.dynamic
            .get(i)
            .map_or(0.0, |d| (d * (1.0 + DYNAMIC_RESERVE)).min(1.0))
    };
    let shortest = |i: usize| {
        (tb[i] * (1.0 - radius[i]))
            .max(MIN_DURATION)
            .max(tb[i] * dynamic(i))
    };
    for i in (0..nl).filter(|&i| free[i]) {
        push_row(&[(nv + i, 1.0)], tb[i] * (1.0 + radius[i]), &mut b);
        push_row(&[(nv + i, -1.0)], -shortest(i), &mut b);
    }
    let n = nv + nl;

    // Cost: total duration, plus the snap relative to the base's as a
    // tie-break.
    let h = hessian(setup, tb);
    let mut hx = vec![0.0; nv];
    crate::planner::solver::sym_upper_mul_add(&h, base.x, &mut hx);
    let j_base: f64 = hx.iter().zip(base.x).map(|(a, b)| a * b).sum();
    let total: f64 = tb.iter().sum();
    let scale = if j_base > 0.0 {
        SNAP_WEIGHT * total / j_base
    } else {
        SNAP_WEIGHT
    };
    let mut ptrip: Vec<(usize, usize, f64)> = Vec::with_capacity(h.nzval.len());
    for c in 0..h.n {
        for k in h.colptr[c]..h.colptr[c + 1] {
            ptrip.push((c, h.rowval[k], 2.0 * scale * h.nzval[k]));
        }
    }
    let p = csc_from_triplets(n, n, ptrip);
    let mut q = vec![0.0; n];
    for (i, qi) in q[nv..].iter_mut().enumerate() {
        *qi = if free[i] { 1.0 } else { 0.0 };
    }
    let t0 = Instant::now();
    let solved = solve_step(&p, &q, &b, n_eq, setup.np1());
    counts.solves += 1;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    counts.solve_ms += ms;
    tracing::debug!(rows = b.len(), vars = n, ms, "timing step solved");
    let (status, x) = solved?;
    if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        tracing::debug!(?status, "timing step has no solution");
        return None;
    }
    // Rows whose slack at the step's solution is small: they bind.
    let binding: Vec<GridRow> = (0..rows.len())
        .filter_map(|k| {
            let tag = tags[k]?;
            let row = &b[first_bound + k];
            let slack = row.rhs - row.value(&x);
            (slack <= BINDING_NEAR * rows[k].row.rhs.abs()).then_some(tag)
        })
        .collect();
    let interior = (0..nl).filter(|&i| free[i]).all(|i| {
        let (lo, hi) = (shortest(i), tb[i] * (1.0 + radius[i]));
        x[nv + i] > lo + ON_BOUND * tb[i] && x[nv + i] < hi - ON_BOUND * tb[i]
    });
    let durations = (0..nl)
        .map(|i| {
            if free[i] {
                x[nv + i].clamp(shortest(i), tb[i] * (1.0 + radius[i]))
            } else {
                tb[i]
            }
        })
        .collect();
    Some(Proposal {
        durations,
        binding,
        interior,
    })
}

/// The step solved with the points its equalities pin (start state,
/// waypoints, rest, the durations the mission gives) eliminated, as the QP
/// itself does (`Elimination::pinned`): the same sparse rows, fewer of
/// them, on fewer columns (paper: 245 → 189 variables, 56 fewer rows).
/// When the elimination declines, the step as written. `rows` are the
/// `n_eq` equalities, then the inequalities; the solution is in the step's
/// own variables (control points, then durations).
fn solve_step(
    p: &CscMatrix<f64>,
    q: &[f64],
    rows: &[Row],
    n_eq: usize,
    block: usize,
) -> Option<(SolverStatus, Vec<f64>)> {
    let cones = |n_eq: usize, n_ineq: usize| -> Vec<SupportedConeT<f64>> {
        [ZeroConeT(n_eq), NonnegativeConeT(n_ineq)]
            .into_iter()
            .zip([n_eq, n_ineq])
            .filter_map(|(c, k)| (k > 0).then_some(c))
            .collect()
    };
    let Some((e, kept)) = Elimination::pinned(p.n, &rows[..n_eq]) else {
        let (a, b) = to_csc(p.n, rows.iter());
        let (status, sol) = clarabel_solve(p, q, &a, &b, &cones(n_eq, rows.len() - n_eq), true)?;
        return Some((status, sol.x));
    };
    let (pz, qz) = e.project_cost(p, q, block);
    let eqs: Vec<Row> = kept.iter().map(|&i| e.project_row(&rows[i])).collect();
    let mut ineqs: Vec<Row> = Vec::with_capacity(rows.len() - n_eq);
    for r in &rows[n_eq..] {
        let r = e.project_row(r);
        if !r.entries.is_empty() {
            ineqs.push(r);
        } else if r.rhs < -PINNED_TOL * r.rhs.abs().max(1.0) {
            // A row on pinned points alone that they break: no step.
            return Some((SolverStatus::PrimalInfeasible, vec![]));
        }
    }
    let (a, b) = to_csc(e.n_free, eqs.iter().chain(&ineqs));
    let (status, sol) = clarabel_solve(&pz, &qz, &a, &b, &cones(eqs.len(), ineqs.len()), true)?;
    Some((status, e.expand(&sol.x)))
}
