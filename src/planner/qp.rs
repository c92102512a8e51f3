//! The minimum-snap QP for fixed leg durations, in Clarabel's form, solved by
//! "solve, check, add": equalities and the corridor rows first, then every
//! other bound row the solution breaks, until none is broken. Every bound is
//! written on Bernstein control points (of the curve or of its derivatives),
//! so a solution that keeps them keeps the bound for every t.

use super::bernstein::{basis, derivative_energy, endpoint_derivative, falling};
use super::eliminate::{csc_from_triplets, Elimination};
use super::error::Limit;
use super::verify::PolySeg;
use super::{CorridorMode, PlannerConfig, StartState};
use crate::mission::Corridor;
use crate::qp_json::{Cones, Csc, QpJson};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use morphlink_vehicle::Vehicle;
use nalgebra::{Matrix3, Vector3};
use std::time::Instant;

/// Rows are tightened by this much (m, on arm and corridor rows) so that the
/// solver's own tolerance cannot put the curve past a bound.
const LENGTH_MARGIN: f64 = 1e-7;
/// Relative tightening of rate bounds, for the same reason.
const RATE_MARGIN: f64 = 1e-6;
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

/// One leg with everything the QP needs, validated.
#[derive(Debug, Clone)]
pub(crate) struct LegGeom {
    pub item: u16,
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    /// Unit direction from → to.
    pub dir: Vector3<f64>,
    /// I − e·eᵀ: maps r − from to the lateral offset d(t).
    pub lateral: Matrix3<f64>,
    pub corridor: Option<Corridor>,
    pub speed: Option<f64>,
    pub arm_at_end: Option<f64>,
    pub hold: f64,
    pub duration: Option<f64>,
}

/// The validated inputs of one planning problem.
pub(crate) struct Setup<'a> {
    pub vehicle: &'a Vehicle,
    pub start: StartState,
    pub legs: Vec<LegGeom>,
    pub cfg: &'a PlannerConfig,
    pub degree: usize,
}

impl Setup<'_> {
    fn np1(&self) -> usize {
        self.degree + 1
    }

    /// Column of control point `k` of dimension `dim` on segment `seg`.
    pub fn var(&self, seg: usize, dim: usize, k: usize) -> usize {
        (seg * 4 + dim) * self.np1() + k
    }

    pub fn n_vars(&self) -> usize {
        self.legs.len() * 4 * self.np1()
    }

    /// Orders of derivative forced to zero where the vehicle comes to rest
    /// (end of the plan, holds): 1..4, or 1..3 for degree 6 so that a single
    /// leg still has a solution.
    pub fn rest_orders(&self) -> usize {
        4.min(self.degree - 3)
    }

    /// Samples h for a corridor in `Samples` mode (the corridor's own h wins).
    pub fn samples_for(&self, c: &Corridor) -> Option<u32> {
        match self.cfg.corridor {
            CorridorMode::ControlPoints => None,
            CorridorMode::Samples(h) => Some(if c.samples > 0 { c.samples } else { h }),
        }
    }
}

/// A sparse linear row aᵀx (≤ or =) rhs.
#[derive(Debug, Clone)]
pub(crate) struct Row {
    pub entries: Vec<(usize, f64)>,
    pub rhs: f64,
}

impl Row {
    fn value(&self, x: &[f64]) -> f64 {
        self.entries.iter().map(|&(j, a)| a * x[j]).sum()
    }
}

/// A candidate inequality: `row` goes to the solver (tightened), `bound` is
/// what the check compares against.
#[derive(Debug, Clone)]
struct Ineq {
    row: Row,
    bound: f64,
    leg: usize,
    limit: Limit,
}

/// A row `grid_refinement` added at one instant of one leg: where the
/// check found a breach. Trial timings of the automatic timing start from
/// the previous trial's rows (at the same normalized time), so that each
/// solve does not rediscover them a round at a time. Any such row holds for
/// every plan that keeps its limit at that instant, so starting with it
/// loses no plan that keeps every limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GridRow {
    pub leg: usize,
    /// Channel of `grid_refinement` (0..6 velocity, acceleration; 6 cruise
    /// speed; 7..10 corridor samples).
    pub channel: usize,
    /// Normalized time on the leg, 0..1.
    pub s: f64,
    /// Sign of the value bounded.
    pub sign: f64,
}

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
    },
    Numerical(String),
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
            let (status, sol) = clarabel_solve(&pz, &qz, &none, &[], &[])?;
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
    let mut solves = 0;
    let mut solve_ms = 0.0;
    let mut round = 0;
    loop {
        round += 1;
        if round > MAX_ROUNDS {
            active.iter_mut().for_each(|a| *a = true);
        }
        let rows: Vec<&Ineq> = cands
            .iter()
            .zip(&active)
            .filter_map(|(c, &a)| a.then_some(c))
            .collect();
        let out = match &reduced {
            Some(r) => match solve_reduced(r, eqs.len(), &rows) {
                Some(out) => out,
                // A numerical failure on the reduced problem: the full one.
                None => solve_once(setup, &p, &q, &eqs, &rows),
            },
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
                });
            }
            other => return Err(SolveError::Numerical(format!("{other:?}"))),
        };
        let mut added = false;
        for (c, a) in cands.iter().zip(active.iter_mut()) {
            if !*a && c.row.value(&x) > c.bound + CHECK_TOL {
                *a = true;
                added = true;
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
            if arm_is_constant(setup) {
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

/// No corridor, no required arm length and the arm at rest at the start.
fn arm_is_constant(setup: &Setup) -> bool {
    setup.start.arm_rate == 0.0
        && setup
            .legs
            .iter()
            .all(|g| g.corridor.is_none() && g.arm_at_end.is_none())
}

/// P, q, A, b and the cone sizes, kept for `export_qp`.
type Problem = (CscMatrix<f64>, Vec<f64>, CscMatrix<f64>, Vec<f64>, Cones);

struct SolveOutput {
    status: SolverStatus,
    x: Vec<f64>,
    z: Vec<f64>,
    solve_ms: f64,
    problem: Option<Problem>,
}

impl SolveOutput {
    fn export(&self, x: Vec<f64>) -> Option<QpJson> {
        let (p, q, a, b, cones) = self.problem.as_ref()?;
        Some(QpJson {
            n: p.n,
            m: a.m,
            p: Csc::from_clarabel(p),
            q: q.clone(),
            a: Csc::from_clarabel(a),
            b: b.clone(),
            cones: *cones,
            x,
            solve_time_s: self.solve_ms / 1e3,
        })
    }
}

/// y += P·x for P given by its upper triangle (symmetric).
fn sym_upper_mul_add(p: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
    for c in 0..p.n {
        for i in p.colptr[c]..p.colptr[c + 1] {
            let (r, v) = (p.rowval[i], p.nzval[i]);
            y[r] += v * x[c];
            if r != c {
                y[c] += v * x[r];
            }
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

/// Solve over the free control points only; `None` on a numerical failure
/// (after the same retries as the full problem) or a row on pinned points
/// alone that they break (the full problem then says which). The output is
/// in the full problem's terms: x for every control point, duals with zeros
/// in place of the `n_eq` eliminated equalities and of the rows left out.
fn solve_reduced(r: &Reduced, n_eq: usize, ineqs: &[&Ineq]) -> Option<SolveOutput> {
    // A row on pinned points alone is a constant: left out when it holds.
    let mut kept = Vec::with_capacity(ineqs.len());
    let mut rows: Vec<Row> = Vec::with_capacity(ineqs.len());
    for (i, c) in ineqs.iter().enumerate() {
        let row = r.e.project_row(&c.row);
        if !row.entries.is_empty() {
            kept.push(i);
            rows.push(row);
        } else if row.rhs < -CHECK_TOL {
            return None;
        }
    }
    let (a, b) = to_csc(r.e.n_free, r.eqs.iter().chain(&rows));
    let mut cones: Vec<SupportedConeT<f64>> = Vec::with_capacity(2);
    if !r.eqs.is_empty() {
        cones.push(ZeroConeT(r.eqs.len()));
    }
    if !rows.is_empty() {
        cones.push(NonnegativeConeT(rows.len()));
    }
    let t = Instant::now();
    let (status, sol) = clarabel_solve(&r.p, &r.q, &a, &b, &cones)?;
    if is_numerical_failure(status) {
        return None;
    }
    let mut z = vec![0.0; n_eq + ineqs.len()];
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

fn is_numerical_failure(status: SolverStatus) -> bool {
    matches!(
        status,
        SolverStatus::NumericalError
            | SolverStatus::InsufficientProgress
            | SolverStatus::MaxIterations
    )
}

/// What one Clarabel run leaves: primal x and dual z.
struct ClarabelSolution {
    x: Vec<f64>,
    z: Vec<f64>,
}

/// Clarabel with the retry ladder; `None` when it refuses the problem.
fn clarabel_solve(
    p: &CscMatrix<f64>,
    q: &[f64],
    a: &CscMatrix<f64>,
    b: &[f64],
    cones: &[SupportedConeT<f64>],
) -> Option<(SolverStatus, ClarabelSolution)> {
    // Default settings without iterative refinement first: the KKT solves
    // are accurate enough here (convergence is judged on the true
    // residuals) and refinement cost about half the solve time. On a
    // numerical failure retry with refinement, stronger regularization and
    // more iterations, then also without equilibration.
    let mut solver = None;
    for attempt in 0..3 {
        let mut settings = DefaultSettings {
            verbose: false,
            iterative_refinement_enable: attempt >= 1,
            ..DefaultSettings::default()
        };
        if attempt >= 1 {
            settings.static_regularization_constant = 1e-7;
            settings.max_iter = 400;
            settings.reduced_tol_gap_abs = 1e-6;
            settings.reduced_tol_gap_rel = 1e-6;
            settings.reduced_tol_feas = 1e-6;
        }
        if attempt == 2 {
            settings.equilibrate_enable = false;
        }
        let mut s = match DefaultSolver::new(p, q, a, b, cones, settings) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("clarabel refused the problem: {e}");
                return None;
            }
        };
        s.solve();
        let status = s.solution.status;
        solver = Some(s);
        if !is_numerical_failure(status) {
            break;
        }
    }
    let solver = solver.expect("at least one attempt");
    let sol = solver.solution;
    Some((sol.status, ClarabelSolution { x: sol.x, z: sol.z }))
}

fn solve_once(
    setup: &Setup,
    p: &CscMatrix<f64>,
    q: &[f64],
    eqs: &[Row],
    ineqs: &[&Ineq],
) -> SolveOutput {
    let n = setup.n_vars();
    let rows = eqs.iter().chain(ineqs.iter().map(|c| &c.row));
    let (a, b) = to_csc(n, rows);
    let cones: Vec<SupportedConeT<f64>> = if ineqs.is_empty() {
        vec![ZeroConeT(eqs.len())]
    } else {
        vec![ZeroConeT(eqs.len()), NonnegativeConeT(ineqs.len())]
    };
    let t = Instant::now();
    let Some((status, sol)) = clarabel_solve(p, q, &a, &b, &cones) else {
        return SolveOutput {
            status: SolverStatus::NumericalError,
            x: vec![],
            z: vec![],
            solve_ms: 0.0,
            problem: None,
        };
    };
    let solve_ms = t.elapsed().as_secs_f64() * 1e3;
    let problem = setup.cfg.export_qp.then(|| {
        (
            p.clone(),
            q.to_vec(),
            a.clone(),
            b.clone(),
            Cones {
                zero: eqs.len(),
                nonneg: ineqs.len(),
            },
        )
    });
    SolveOutput {
        status,
        x: sol.x,
        z: sol.z,
        solve_ms,
        problem,
    }
}

/// Rows (in order) to a CSC matrix and right-hand side.
fn to_csc<'r>(n: usize, rows: impl Iterator<Item = &'r Row>) -> (CscMatrix<f64>, Vec<f64>) {
    let mut trip: Vec<(usize, usize, f64)> = Vec::new();
    let mut b = Vec::new();
    for (i, r) in rows.enumerate() {
        for &(j, v) in &r.entries {
            if v != 0.0 {
                trip.push((j, i, v));
            }
        }
        b.push(r.rhs);
    }
    let m = b.len();
    (csc_from_triplets(m, n, trip), b)
}

/// The exact cost μr Σ∫‖r⁽⁴⁾‖² + μl Σ∫ l̈², upper triangle, block diagonal
/// per segment and dimension, scaled so its largest entry is about 1 (the
/// optimum does not change).
fn hessian(setup: &Setup, durations: &[f64]) -> CscMatrix<f64> {
    let n = setup.degree;
    let np1 = setup.np1();
    let blocks: Vec<[Vec<Vec<f64>>; 2]> = durations
        .iter()
        .map(|&t| {
            [
                derivative_energy(n, 4, t)
                    .into_iter()
                    .map(|r| r.into_iter().map(|v| v * setup.cfg.mu_r).collect())
                    .collect(),
                derivative_energy(n, 2, t)
                    .into_iter()
                    .map(|r| r.into_iter().map(|v| v * setup.cfg.mu_l).collect())
                    .collect(),
            ]
        })
        .collect();
    let scale = blocks
        .iter()
        .flat_map(|b| b.iter())
        .flat_map(|m| (0..np1).map(move |i| m[i][i]))
        .fold(0.0f64, f64::max);
    let scale = if scale > 0.0 { 1.0 / scale } else { 1.0 };
    let nv = setup.n_vars();
    let mut colptr = Vec::with_capacity(nv + 1);
    colptr.push(0);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for (seg, b) in blocks.iter().enumerate() {
        for dim in 0..4 {
            let m = if dim < 3 { &b[0] } else { &b[1] };
            let base = setup.var(seg, dim, 0);
            for c in 0..np1 {
                for (r, row) in m.iter().enumerate().take(c + 1) {
                    let v = row[c];
                    if v != 0.0 {
                        rowval.push(base + r);
                        nzval.push(v * scale);
                    }
                }
                colptr.push(rowval.len());
            }
        }
    }
    CscMatrix::new(nv, nv, colptr, rowval, nzval)
}

/// Waypoints, start state, continuity of derivatives 0..4, rest at holds and
/// at the end. Derivative rows are written on differenced control points
/// (divided by n!/(n−k)!/T^k) to keep their coefficients near 1.
fn equalities(setup: &Setup, durations: &[f64]) -> Vec<Row> {
    let n = setup.degree;
    let legs = &setup.legs;
    let nl = legs.len();
    let rest = setup.rest_orders();
    let mut rows = Vec::new();
    // k-th derivative (w.r.t. t) at an end of segment `seg`, times `mul`.
    let deriv = |seg: usize, dim: usize, k: usize, at_end: bool, mul: f64| {
        let w = endpoint_derivative(n, k, at_end);
        let scale = mul / durations[seg].powi(k as i32);
        w.into_iter()
            .enumerate()
            .filter(|(_, v)| *v != 0.0)
            .map(|(j, v)| (setup.var(seg, dim, j), v * scale))
            .collect::<Vec<_>>()
    };
    let s = &setup.start;
    let start_vals = [
        [s.pos.x, s.vel.x, s.acc.x, s.jerk.x],
        [s.pos.y, s.vel.y, s.acc.y, s.jerk.y],
        [s.pos.z, s.vel.z, s.acc.z, s.jerk.z],
    ];
    #[allow(clippy::needless_range_loop)] // dim indexes several tables
    for dim in 0..4 {
        let is_arm = dim == 3;
        // Start: position, velocity, acceleration, jerk (arm: length and rate).
        let mut starts: Vec<f64> = if is_arm {
            vec![s.arm, s.arm_rate]
        } else {
            start_vals[dim].to_vec()
        };
        if is_arm {
            // The servo starts smoothly: no arm acceleration, jerk or snap
            // at the start (the arm's rate may be nonzero).
            starts.extend(std::iter::repeat_n(0.0, rest - 1));
        }
        for (k, &v) in starts.iter().enumerate() {
            let mul = durations[0].powi(k as i32) / falling(n, k);
            rows.push(Row {
                entries: deriv(0, dim, k, false, mul),
                rhs: v * mul,
            });
        }
        for i in 0..nl {
            let last = i + 1 == nl;
            if is_arm {
                if let Some(l) = legs[i].arm_at_end {
                    rows.push(Row {
                        entries: vec![(setup.var(i, 3, n), 1.0)],
                        rhs: l,
                    });
                }
            } else {
                rows.push(Row {
                    entries: vec![(setup.var(i, dim, n), 1.0)],
                    rhs: legs[i].to[dim],
                });
            }
            if last {
                // End in hover: position derivatives 1..4 (arm rate and
                // acceleration) vanish.
                let orders = if is_arm { 2 } else { rest };
                for k in 1..=orders {
                    let mul = durations[i].powi(k as i32) / falling(n, k);
                    rows.push(Row {
                        entries: deriv(i, dim, k, true, mul),
                        rhs: 0.0,
                    });
                }
                continue;
            }
            // Junction i | i+1.
            if is_arm {
                rows.push(Row {
                    entries: vec![(setup.var(i, 3, n), 1.0), (setup.var(i + 1, 3, 0), -1.0)],
                    rhs: 0.0,
                });
            } else {
                rows.push(Row {
                    entries: vec![(setup.var(i + 1, dim, 0), 1.0)],
                    rhs: legs[i].to[dim],
                });
            }
            if legs[i].hold > 0.0 {
                // At rest through the hold: derivatives vanish on both sides.
                for k in 1..=rest {
                    for (seg, at_end) in [(i, true), (i + 1, false)] {
                        let mul = durations[seg].powi(k as i32) / falling(n, k);
                        rows.push(Row {
                            entries: deriv(seg, dim, k, at_end, mul),
                            rhs: 0.0,
                        });
                    }
                }
            } else {
                for k in 1..=4.min(n) {
                    let tr = durations[i].min(durations[i + 1]);
                    let mul = tr.powi(k as i32) / falling(n, k);
                    let mut e = deriv(i, dim, k, true, mul);
                    e.extend(deriv(i + 1, dim, k, false, -mul));
                    rows.push(Row {
                        entries: e,
                        rhs: 0.0,
                    });
                }
            }
        }
    }
    rows
}

/// Every bound row, per leg: arm range and rate, (velocity, acceleration),
/// and the corridor rows of the chosen mode.
fn candidates(setup: &Setup, durations: &[f64]) -> Vec<Ineq> {
    let n = setup.degree;
    let v = setup.vehicle;
    let mut out = Vec::new();
    let push =
        |out: &mut Vec<Ineq>, leg, limit, entries: Vec<(usize, f64)>, bound: f64, tight: f64| {
            out.push(Ineq {
                row: Row {
                    entries,
                    rhs: bound - tight,
                },
                bound,
                leg,
                limit,
            })
        };
    for (i, leg) in setup.legs.iter().enumerate() {
        let t = durations[i];
        // Arm within [l_min, l_max] on its control points.
        // Control points that equalities pin (start length and rate, a
        // required length at either end) may sit on a bound: no tightening.
        let rest = setup.rest_orders();
        let last = i + 1 == setup.legs.len();
        let end_run = if leg.hold > 0.0 {
            rest
        } else if last {
            2
        } else {
            0
        };
        let prev = i.checked_sub(1).map(|p| &setup.legs[p]);
        let pinned = |k: usize| {
            (i == 0 && k <= rest)
                || (leg.arm_at_end.is_some() && k >= n - end_run)
                || prev.is_some_and(|p| {
                    p.arm_at_end.is_some() && k <= if p.hold > 0.0 { rest } else { 0 }
                })
        };
        for k in 0..=n {
            let c = setup.var(i, 3, k);
            let m = if pinned(k) { 0.0 } else { LENGTH_MARGIN };
            push(&mut out, i, Limit::ArmRange, vec![(c, 1.0)], v.arm.max, m);
            push(&mut out, i, Limit::ArmRange, vec![(c, -1.0)], -v.arm.min, m);
        }
        // First differences of control points bound the first derivative:
        // l̇ control points are n/T·(c_{k+1} − c_k).
        let first = |dim: usize, k: usize, sign: f64| {
            vec![
                (setup.var(i, dim, k + 1), sign),
                (setup.var(i, dim, k), -sign),
            ]
        };
        let rate = v.arm.rate_max * t / n as f64;
        for k in 0..n {
            for sign in [1.0, -1.0] {
                let m = if pinned(k) || pinned(k + 1) {
                    0.0
                } else {
                    rate * RATE_MARGIN
                };
                push(&mut out, i, Limit::ArmRate, first(3, k, sign), rate, m);
            }
        }
        if let Some(c) = &leg.corridor {
            match setup.samples_for(c) {
                None => {
                    // Offset control points ± (M(c_k − from))_a plus l's c_k.
                    for k in 0..=n {
                        let mut wk = vec![0.0; n + 1];
                        wk[k] = 1.0;
                        out.extend(corridor_rows(setup, i, &wk, c.half_width));
                    }
                }
                Some(h) => {
                    for j in 1..=h {
                        let s = j as f64 / (h as f64 + 1.0);
                        out.extend(corridor_rows(setup, i, &basis(n, s), c.half_width));
                    }
                }
            }
        }
    }
    if arm_is_constant(setup) {
        // The arm's solution is known and inside its bounds (see `solve`):
        // its rows would only add rounds for solver-tolerance noise.
        out.retain(|c| !matches!(c.limit, Limit::ArmRange | Limit::ArmRate));
    }
    out
}

/// Corridor rows ±e_a·d(s) + l(s) ≤ δ for each world axis a, where the
/// curve's value is Σ_k w_k c_k (w: a control point's indicator, or the
/// Bernstein basis at a sample).
fn corridor_rows(setup: &Setup, leg: usize, w: &[f64], delta: f64) -> Vec<Ineq> {
    (0..3)
        .flat_map(|a| [1.0, -1.0].map(|sign| (a, sign)))
        .filter_map(|(a, sign)| corridor_row(setup, leg, w, delta, a, sign))
        .collect()
}

/// One corridor row; `None` on an axis the leg runs along (no offset there:
/// l ≤ δ follows from the other axes' rows, and a duplicate pair would
/// degenerate the KKT system).
fn corridor_row(
    setup: &Setup,
    leg: usize,
    w: &[f64],
    delta: f64,
    a: usize,
    sign: f64,
) -> Option<Ineq> {
    let g = &setup.legs[leg];
    let m = g.lateral.row(a);
    if (0..3).all(|b| m[b].abs() < 1e-12) {
        return None;
    }
    // e_a·d = Σ_b M_ab (r_b − from_b).
    let offset0: f64 = (0..3).map(|b| m[b] * g.from[b]).sum();
    let mut e = Vec::new();
    for (k, &wk) in w.iter().enumerate() {
        if wk == 0.0 {
            continue;
        }
        for b in 0..3 {
            if m[b] != 0.0 {
                e.push((setup.var(leg, b, k), sign * m[b] * wk));
            }
        }
        e.push((setup.var(leg, 3, k), wk));
    }
    let bound = delta + sign * offset0;
    Some(Ineq {
        row: Row {
            entries: e,
            rhs: bound - LENGTH_MARGIN,
        },
        bound,
        leg,
        limit: Limit::Corridor,
    })
}

/// Rows checked on the verification grid rather than on control points,
/// added at each local worst breach ("solve, check, add"):
/// - per-axis velocity and acceleration (and a leg's cruise speed along it):
///   the control polygon of a rest-to-rest degree-7 piece overstates its
///   peak speed about threefold, so a hull bound would cost much time;
/// - the corridor in `Samples` mode, where the paper's h points only hold
///   at those instants.
///
/// `None` when nothing is broken. `seen` keeps rows from being added twice.
fn grid_refinement(
    setup: &Setup,
    durations: &[f64],
    x: &[f64],
    kinematic: bool,
    seen: &mut std::collections::HashSet<(usize, usize, usize)>,
) -> Option<Vec<(Ineq, GridRow)>> {
    let np1 = setup.np1();
    let v = setup.vehicle;
    let mut extra = Vec::new();
    let mut broken = false;
    for (i, g) in setup.legs.iter().enumerate() {
        let samples_corridor = g.corridor.filter(|c| setup.samples_for(c).is_some());
        if !kinematic && samples_corridor.is_none() {
            continue;
        }
        let t = durations[i];
        let control: [Vec<f64>; 4] =
            std::array::from_fn(|d| x[setup.var(i, d, 0)..][..np1].to_vec());
        let poly = PolySeg::new(0.0, t, &control, 2);
        let steps = grid_steps(setup, t);
        let grid = |j: usize| j as f64 / steps as f64;
        // Channels: 0..3 velocity, 3..6 acceleration per axis, 6 cruise
        // speed along the leg, 7..10 corridor per axis. Each gives (value,
        // bound) at s; both signs are covered by |value|.
        let mut channels: Vec<usize> = Vec::new();
        if kinematic {
            channels.extend(0..6);
            if g.speed.is_some() {
                channels.push(6);
            }
        }
        if samples_corridor.is_some() {
            channels.extend(7..10);
        }
        for ch in channels {
            let eval = |s: f64| -> (f64, f64) {
                match ch {
                    0..=2 => {
                        let vb = g.speed.map_or(v.limits.velocity_max[ch], |sp| {
                            sp.min(v.limits.velocity_max[ch])
                        });
                        (poly.value(ch, 1, s), vb)
                    }
                    3..=5 => (poly.value(ch - 3, 2, s), v.limits.acceleration_max[ch - 3]),
                    6 => {
                        let vel: f64 = (0..3).map(|a| g.dir[a] * poly.value(a, 1, s)).sum();
                        (vel, g.speed.unwrap_or(f64::INFINITY))
                    }
                    _ => {
                        let r = Vector3::new(
                            poly.value(0, 0, s),
                            poly.value(1, 0, s),
                            poly.value(2, 0, s),
                        );
                        let d = g.lateral * (r - g.from);
                        let l = poly.value(3, 0, s);
                        let c = samples_corridor.expect("corridor channel");
                        // |d_a| + l ≤ δ  ⇔  |d_a| ≤ δ − l.
                        (d[ch - 7], c.half_width - l)
                    }
                }
            };
            let vals: Vec<(f64, f64)> = (0..=steps).map(|j| eval(grid(j))).collect();
            let excess = |j: usize| vals[j].0.abs() - vals[j].1;
            let any_broken = (0..=steps).any(|j| excess(j) > vals[j].1.abs() * 1e-9 + 1e-12);
            if !any_broken {
                continue;
            }
            broken = true;
            // Rows at every local maximum of |value| close to its bound, so
            // that neighbouring peaks do not need a round each.
            #[allow(clippy::needless_range_loop)] // j is also a grid index
            for j in 0..=steps {
                let e = excess(j);
                let near = e > -0.02 * vals[j].1.abs();
                let left = if j > 0 {
                    excess(j - 1)
                } else {
                    f64::NEG_INFINITY
                };
                let right = if j < steps {
                    excess(j + 1)
                } else {
                    f64::NEG_INFINITY
                };
                if !(near && e >= left && e > right && seen.insert((i, ch, j))) {
                    continue;
                }
                let s = grid(j);
                let sign = vals[j].0.signum();
                if let Some(row) = grid_row(setup, durations, i, ch, s, sign) {
                    let g = GridRow {
                        leg: i,
                        channel: ch,
                        s,
                        sign,
                    };
                    extra.push((row, g));
                }
            }
        }
    }
    (broken && !extra.is_empty()).then_some(extra)
}

/// Steps of the verification grid on a leg of duration `t`.
fn grid_steps(setup: &Setup, t: f64) -> usize {
    (t / setup.cfg.verify_step).ceil().max(1.0) as usize
}

/// The row of `grid_refinement`'s channel `ch` at normalized time `s` of
/// leg `i`, bounding the value of sign `sign`; `None` for a corridor axis
/// the leg runs along.
fn grid_row(
    setup: &Setup,
    durations: &[f64],
    i: usize,
    ch: usize,
    s: f64,
    sign: f64,
) -> Option<Ineq> {
    let g = &setup.legs[i];
    let v = setup.vehicle;
    let t = durations[i];
    match ch {
        0..=6 => {
            let order = if (3..=5).contains(&ch) { 2 } else { 1 };
            let dims: Vec<(usize, f64)> = match ch {
                0..=2 => vec![(ch, 1.0)],
                3..=5 => vec![(ch - 3, 1.0)],
                _ => (0..3).map(|a| (a, g.dir[a])).collect(),
            };
            let bound = match ch {
                0..=2 => g.speed.map_or(v.limits.velocity_max[ch], |sp| {
                    sp.min(v.limits.velocity_max[ch])
                }),
                3..=5 => v.limits.acceleration_max[ch - 3],
                _ => g.speed?,
            };
            Some(kinematic_row(setup, i, t, s, order, &dims, sign, bound))
        }
        _ => {
            let c = g.corridor.filter(|c| setup.samples_for(c).is_some())?;
            corridor_row(
                setup,
                i,
                &basis(setup.degree, s),
                c.half_width,
                ch - 7,
                sign,
            )
        }
    }
}

/// sign·Σ_dims w·x_dim^{(order)}(s) ≤ bound at one instant, written on the
/// differenced control points (scaled by T^order/(n!/(n−order)!)).
#[allow(clippy::too_many_arguments)]
fn kinematic_row(
    setup: &Setup,
    leg: usize,
    t: f64,
    s: f64,
    order: usize,
    dims: &[(usize, f64)],
    sign: f64,
    bound: f64,
) -> Ineq {
    let n = setup.degree;
    let b = basis(n - order, s);
    let diff = super::bernstein::difference(n, order);
    let scale = t.powi(order as i32) / falling(n, order);
    let mut e = Vec::new();
    for &(dim, w) in dims {
        if w == 0.0 {
            continue;
        }
        for (r, bk) in b.iter().enumerate() {
            for (k, dk) in diff[r].iter().enumerate() {
                if *dk != 0.0 {
                    e.push((setup.var(leg, dim, k), sign * w * bk * dk));
                }
            }
        }
    }
    let bound = bound * scale;
    Ineq {
        row: Row {
            entries: e,
            rhs: bound * (1.0 - RATE_MARGIN),
        },
        bound,
        leg,
        limit: if order == 2 {
            Limit::Acceleration
        } else {
            Limit::Velocity
        },
    }
}
