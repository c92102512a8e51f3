//! The minimum-snap QP for fixed leg durations, in Clarabel's form, solved by
//! "solve, check, add": equalities and the corridor rows first, then every
//! other bound row the solution breaks, until none is broken. Every bound is
//! written on Bernstein control points (of the curve or of its derivatives),
//! so a solution that keeps them keeps the bound for every t.

use super::cost::hessian;
use super::eliminate::Elimination;
use super::problem::Setup;
use super::rows::{
    arm, candidates, equalities, grid_refinement, grid_row, grid_steps, GridRow, Ineq, Row,
};
use super::solver::{
    clarabel_solve, is_numerical_failure, solve_once, sym_upper_mul_add, to_csc, SolveOutput,
};
use crate::planner::error::Limit;
use crate::qp_json::QpJson;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT};
use std::time::Instant;

/// A candidate row counts as broken above its bound by more than this.
const CHECK_TOL: f64 = 1e-10;
/// Rounds of "solve, check, add" before every candidate row goes in at once.
const MAX_ROUNDS: usize = 12;
/// A grid row is handed on to the next trial timing when its value is
/// within this fraction of its bound.
const WARM_NEAR: f64 = 0.02;
/// Eliminate every equality from this many control points on (≈ 20 legs of
/// degree 11). Below it the extra unconstrained solve and the projections
/// cost about what the smaller KKT system saves (paper mission, 5 legs:
/// −3 % instructions at degree 7, 18 interior-point iterations instead of
/// 11, but automatic timing needed more solves); small plans eliminate only
/// the control points the equalities pin (`Elimination::pinned`).
pub(crate) const ELIMINATE_FROM_VARS: usize = 1000;

/// What the QP solved for.
pub(crate) struct Solution {
    /// Control points per leg: x, y, z, l.
    pub control: Vec<[Vec<f64>; 4]>,
    pub solves: usize,
    pub solve_ms: f64,
    pub variables: usize,
    pub equalities: usize,
    pub inequalities: usize,
    pub qp: Option<QpJson>,
    /// Every grid row in the final QP (see [`GridRow`]).
    pub grid_rows: Vec<GridRow>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SolveError {
    /// The certificate's heaviest row, when it names one.
    Infeasible {
        leg: Option<usize>,
        limit: Option<Limit>,
        /// Every leg with a bound row of weight in the certificate (at
        /// least 1 % of the heaviest's), sorted: the legs that conflict.
        implicated: Vec<usize>,
        solves: usize,
        solve_ms: f64,
        /// Every grid row of the QP that had no solution: where its rounds
        /// found breaches at these durations, worth starting from at
        /// longer ones (see [`GridRow`]).
        grid_rows: Vec<GridRow>,
    },
    /// The solver stopped without an answer (its status), after `solves`
    /// rounds that took `solve_ms`: counted like any other solve.
    Numerical {
        status: String,
        solves: usize,
        solve_ms: f64,
    },
}

/// Solve for the control points with the given durations. `kinematic`
/// imposes the per-axis velocity and acceleration bounds (off with
/// `ignore_dynamics`, which reproduces the paper's problem).
pub(crate) fn solve(
    setup: &Setup,
    durations: &[f64],
    kinematic: bool,
    warm: &[GridRow],
) -> Result<Solution, SolveError> {
    let eqs = equalities(setup, durations);
    let mut cands = candidates(setup, durations);
    let mut sampled = std::collections::HashSet::new();
    // Each grid row with its index among the candidates.
    let mut grid_rows: Vec<(GridRow, usize)> = Vec::new();
    for &w in warm {
        let steps = grid_steps(setup, durations[w.leg]);
        let j = (w.s * steps as f64).round() as usize;
        if w.leg < setup.legs.len() && sampled.insert((w.leg, w.channel, j)) {
            let s = j as f64 / steps as f64;
            if let Some(c) = grid_row(setup, durations, w.leg, w.channel, s, w.sign) {
                grid_rows.push((GridRow { s, ..w }, cands.len()));
                cands.push(c);
            }
        }
    }
    let n_warm = grid_rows.len();
    // Start with the corridor rows and every arm-range row. Arm rows only
    // near corridors were fewer, but the arm's minimum-l̈ spline then rings
    // past its range on the legs in between, and each round of adding them
    // cost a whole re-solve (3 rounds at 100 and 200 legs); with them all in
    // from the start one solve suffices (callgrind: 100 legs 6.3 → 4.1 G
    // instructions, 200 legs 12.9 → 8.2 G).
    let n_base = cands.len() - n_warm;
    let mut active: Vec<bool> = cands
        .iter()
        .enumerate()
        .map(|(k, c)| k >= n_base || matches!(c.limit, Limit::Corridor | Limit::ArmRange))
        .collect();
    let p = hessian(setup, durations);
    let q = vec![0.0; setup.n_vars()];
    // The equalities eliminated by construction (see `eliminate`), unless
    // the full QP is to be exported or the elimination declines: on a small
    // plan only the control points the equalities pin to values, on a large
    // one every equality.
    let reduced = if setup.cfg.export_qp {
        None
    } else if setup.n_vars() < ELIMINATE_FROM_VARS {
        // Start state, waypoints and the final rest pin about a third of
        // the control points (paper, degree 7: 56 of 160, and 56 of the 126
        // equality rows): the KKT system loses those rows and columns
        // without any fill-in.
        Elimination::pinned(setup.n_vars(), &eqs).map(|(e, kept)| {
            let (pz, qz) = e.project_cost(&p, &q, setup.np1());
            Reduced {
                eqs: kept.iter().map(|&i| e.project_row(&eqs[i])).collect(),
                eq_index: kept,
                e,
                p: pz,
                q: qz,
            }
        })
    } else {
        Elimination::new(setup.n_vars(), &eqs).and_then(|mut e| {
            // Measure z from the equality-only optimum: the solver's gap
            // tolerance then applies to what the inequalities cost on top
            // of it. (Measured from an arbitrary point, the cost there
            // dwarfs the optimum's and the small arm term ∫l̈² is lost in
            // the tolerance.) Straight lines first, only to keep that
            // unconstrained solve well scaled.
            e.recenter(&straight_lines(setup));
            let (pz, qz) = e.project_cost(&p, &q, setup.np1());
            let none = CscMatrix::new(0, e.n_free, vec![0; e.n_free + 1], vec![], vec![]);
            let (status, sol) = clarabel_solve(&pz, &qz, &none, &[], &[], setup.quick)?;
            if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                return None;
            }
            e.recenter(&e.expand(&sol.x));
            // Moving the origin by w changes only the linear term, to the
            // gradient there: q + P_z·w (≈ 0 at that optimum).
            let mut qz = qz;
            sym_upper_mul_add(&pz, &sol.x, &mut qz);
            Some(Reduced {
                e,
                p: pz,
                q: qz,
                eqs: vec![],
                eq_index: vec![],
            })
        })
    };
    // Each candidate row on the free control points, projected once: a row
    // stays in the QP from the round it enters.
    let mut projected: Vec<Option<Row>> = Vec::new();
    let mut solves = 0;
    let mut solve_ms = 0.0;
    let mut round = 0;
    loop {
        round += 1;
        if round > MAX_ROUNDS {
            active.iter_mut().for_each(|a| *a = true);
        }
        let in_qp: Vec<usize> = (0..cands.len()).filter(|&k| active[k]).collect();
        let rows: Vec<&Ineq> = in_qp.iter().map(|&k| &cands[k]).collect();
        let out = match &reduced {
            Some(r) => {
                match solve_reduced(r, eqs.len(), &cands, &in_qp, &mut projected, setup.quick) {
                    Some(out) => out,
                    // A numerical failure on the reduced problem: the full one.
                    None => solve_once(setup, &p, &q, &eqs, &rows),
                }
            }
            None => solve_once(setup, &p, &q, &eqs, &rows),
        };
        solves += 1;
        solve_ms += out.solve_ms;
        let x = match out.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => out.x.clone(),
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                // The certificate z ≥ 0 weighs the rows that conflict.
                let z_ineq = &out.z[eqs.len()..];
                let heaviest = z_ineq
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
                let z_eq_max = out.z[..eqs.len()]
                    .iter()
                    .fold(0.0f64, |m, v| m.max(v.abs()));
                let (leg, limit) = match heaviest {
                    Some((i, &z)) if z.abs() > 1e-6 * z_eq_max.max(1e-300) => {
                        (Some(rows[i].leg), Some(rows[i].limit))
                    }
                    _ => (None, None),
                };
                let z_max = heaviest.map_or(0.0, |(_, z)| z.abs());
                let mut implicated: Vec<usize> = z_ineq
                    .iter()
                    .zip(&rows)
                    .filter(|(z, _)| leg.is_some() && z.abs() >= 0.01 * z_max)
                    .map(|(_, r)| r.leg)
                    .collect();
                implicated.sort_unstable();
                implicated.dedup();
                return Err(SolveError::Infeasible {
                    leg,
                    limit,
                    implicated,
                    solves,
                    solve_ms,
                    grid_rows: grid_rows.iter().map(|(g, _)| *g).collect(),
                });
            }
            other => {
                return Err(SolveError::Numerical {
                    status: format!("{other:?}"),
                    solves,
                    solve_ms,
                })
            }
        };
        let mut added = false;
        // A leg whose arm rate breaks its bound gets every arm-rate row at
        // once: added one at a time, they cost a round each (50 legs: 49
        // solves, 30 this way).
        let mut rate_legs = std::collections::BTreeSet::new();
        for (c, a) in cands.iter().zip(active.iter_mut()) {
            if !*a && c.row.value(&x) > c.bound + CHECK_TOL {
                *a = true;
                added = true;
                if c.limit == Limit::ArmRate {
                    rate_legs.insert(c.leg);
                }
            }
        }
        if !rate_legs.is_empty() {
            for (c, a) in cands.iter().zip(active.iter_mut()) {
                if c.limit == Limit::ArmRate && rate_legs.contains(&c.leg) {
                    *a = true;
                }
            }
        }
        if let Some(extra) = grid_refinement(setup, durations, &x, kinematic, &mut sampled) {
            for (c, g) in extra {
                grid_rows.push((g, cands.len()));
                cands.push(c);
                active.push(true);
            }
            added = true;
        }
        if !added || round > MAX_ROUNDS {
            let np1 = setup.np1();
            let mut control: Vec<[Vec<f64>; 4]> = (0..setup.legs.len())
                .map(|i| std::array::from_fn(|d| x[setup.var(i, d, 0)..][..np1].to_vec()))
                .collect();
            if arm::is_constant(setup) {
                // Nothing asks the arm to move: its exact optimum is the
                // start length (zero cost; ∫l̈² = 0 with l̇(0) = 0 forces a
                // constant). Write it exactly rather than to solver tolerance.
                for c in &mut control {
                    c[3].iter_mut().for_each(|l| *l = setup.start.arm);
                }
            }
            let n_ineq = active.iter().filter(|a| **a).count();
            return Ok(Solution {
                control,
                solves,
                solve_ms,
                variables: setup.n_vars(),
                equalities: eqs.len(),
                inequalities: n_ineq,
                qp: setup.cfg.export_qp.then(|| out.export(x.clone())).flatten(),
                // Only the rows that (nearly) bind are worth starting from.
                grid_rows: grid_rows
                    .iter()
                    .filter(|(_, k)| {
                        let c = &cands[*k];
                        c.row.value(&x) >= c.bound - WARM_NEAR * c.bound.abs()
                    })
                    .map(|(g, _)| *g)
                    .collect(),
            });
        }
    }
}

/// Control points on each leg's straight line from → to, the arm at its
/// start length: a reference close enough to any plan in scale.
fn straight_lines(setup: &Setup) -> Vec<f64> {
    let n = setup.degree;
    let mut x = vec![0.0; setup.n_vars()];
    for (i, g) in setup.legs.iter().enumerate() {
        for k in 0..=n {
            let s = k as f64 / n as f64;
            for d in 0..3 {
                x[setup.var(i, d, k)] = g.from[d] + s * (g.to[d] - g.from[d]);
            }
            x[setup.var(i, 3, k)] = setup.start.arm;
        }
    }
    x
}

/// The QP with its equalities eliminated (all, or those that pin a
/// control point).
struct Reduced {
    e: Elimination,
    p: CscMatrix<f64>,
    q: Vec<f64>,
    /// The equalities left, in z, and their indices among the full ones.
    eqs: Vec<Row>,
    eq_index: Vec<usize>,
}

/// Solve over the free control points only, with the candidate rows
/// `in_qp` (their projections cached in `projected`); `None` on a numerical
/// failure (after the same retries as the full problem) or a row on pinned
/// points alone that they break (the full problem then says which). The
/// output is in the full problem's terms: x for every control point, duals
/// with zeros in place of the `n_eq` eliminated equalities and of the rows
/// left out.
fn solve_reduced(
    r: &Reduced,
    n_eq: usize,
    cands: &[Ineq],
    in_qp: &[usize],
    projected: &mut Vec<Option<Row>>,
    quick: bool,
) -> Option<SolveOutput> {
    projected.resize(cands.len(), None);
    // A row on pinned points alone is a constant: left out when it holds.
    let mut kept = Vec::with_capacity(in_qp.len());
    for (i, &k) in in_qp.iter().enumerate() {
        let row = projected[k].get_or_insert_with(|| r.e.project_row(&cands[k].row));
        if !row.entries.is_empty() {
            kept.push(i);
        } else if row.rhs < -CHECK_TOL {
            return None;
        }
    }
    let rows = kept
        .iter()
        .map(|&i| projected[in_qp[i]].as_ref().expect("projected above"));
    let (a, b) = to_csc(r.e.n_free, r.eqs.iter().chain(rows));
    let mut cones: Vec<SupportedConeT<f64>> = Vec::with_capacity(2);
    if !r.eqs.is_empty() {
        cones.push(ZeroConeT(r.eqs.len()));
    }
    if !kept.is_empty() {
        cones.push(NonnegativeConeT(kept.len()));
    }
    let t = Instant::now();
    let (status, sol) = clarabel_solve(&r.p, &r.q, &a, &b, &cones, quick)?;
    // A trial (quick) reports the failure as it is: the full problem costs
    // several times the reduced one and, measured at 50 and 100 legs,
    // fails the same way (MaxIterations); the timing then retries from
    // other rows or other durations.
    if is_numerical_failure(status) && !quick {
        return None;
    }
    let mut z = vec![0.0; n_eq + in_qp.len()];
    let (z_eq, z_ineq) = sol.z.split_at(r.eqs.len());
    for (&i, &v) in r.eq_index.iter().zip(z_eq) {
        z[i] = v;
    }
    for (&i, &v) in kept.iter().zip(z_ineq) {
        z[n_eq + i] = v;
    }
    Some(SolveOutput {
        status,
        x: r.e.expand(&sol.x),
        z,
        solve_ms: t.elapsed().as_secs_f64() * 1e3,
        problem: None,
    })
}
