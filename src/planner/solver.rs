//! Clarabel behind one call: settings, the retry ladder, and the problem
//! in Clarabel's form (CSC rows and cones).

use super::eliminate::csc_from_triplets;
use super::problem::Setup;
use super::rows::{Ineq, Row};
use crate::qp_json::{Cones, Csc, QpJson};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use std::time::Instant;

/// Interior-point iterations of a quick (trial) solve; these QPs take
/// about 10 to 26 when they are not close to infeasible. A trial past 30
/// is a proposal at the edge of feasible, which the timing then halves:
/// of 13 trials that reached 50 on the 50-, 100- and 200-leg zig-zags all
/// 13 failed (MaxIterations), and the two that settled at 40 and 41 were
/// followed by the same timings when cut at 30. At 50 they cost about 3.5
/// ordinary solves each (50-leg zig-zag: −6 % planner instructions at 30;
/// the same durations on the paper mission, long_corridors, the zig-zags
/// and the vehicles with 15 % more mass and a 10 % lower thrust
/// coefficient).
const QUICK_MAX_ITER: u32 = 30;

/// Duality gap (absolute and relative) a quick solve stops at. Only the
/// cost's optimality depends on it, a snap integral within 1e-5 of its
/// minimum; every row still holds to `tol_feas`. From 1e-6: 1–2 fewer
/// interior-point iterations a solve, and fewer rounds (paper 13 → 11
/// solves, −15 % planner instructions; long_corridors −6 %; the same
/// durations on both and on the 50- and 100-leg zig-zags).
const QUICK_TOL_GAP: f64 = 1e-5;

/// P, q, A, b and the cone sizes, kept for `export_qp`.
pub(crate) type Problem = (CscMatrix<f64>, Vec<f64>, CscMatrix<f64>, Vec<f64>, Cones);

pub(crate) struct SolveOutput {
    pub status: SolverStatus,
    pub x: Vec<f64>,
    pub z: Vec<f64>,
    pub solve_ms: f64,
    pub problem: Option<Problem>,
}

impl SolveOutput {
    pub fn export(&self, x: Vec<f64>) -> Option<QpJson> {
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
pub(crate) fn sym_upper_mul_add(p: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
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

pub(crate) fn is_numerical_failure(status: SolverStatus) -> bool {
    matches!(
        status,
        SolverStatus::NumericalError
            | SolverStatus::InsufficientProgress
            | SolverStatus::MaxIterations
    )
}

/// What one Clarabel run leaves: primal x and dual z.
pub(crate) struct ClarabelSolution {
    pub x: Vec<f64>,
    pub z: Vec<f64>,
}

/// Clarabel with the retry ladder; `None` when it refuses the problem.
pub(crate) fn clarabel_solve(
    p: &CscMatrix<f64>,
    q: &[f64],
    a: &CscMatrix<f64>,
    b: &[f64],
    cones: &[SupportedConeT<f64>],
    quick: bool,
) -> Option<(SolverStatus, ClarabelSolution)> {
    // Default settings without iterative refinement first: the KKT solves
    // are accurate enough here (convergence is judged on the true
    // residuals) and refinement cost about half the solve time. On a
    // numerical failure retry with refinement, stronger regularization and
    // more iterations, then also without equilibration.
    let mut solver = None;
    let (attempts, max_iter) = if quick { (1, QUICK_MAX_ITER) } else { (3, 400) };
    for attempt in 0..attempts {
        let mut settings = DefaultSettings {
            verbose: false,
            iterative_refinement_enable: attempt >= 1,
            max_iter: if quick {
                max_iter
            } else {
                DefaultSettings::<f64>::default().max_iter
            },
            ..DefaultSettings::default()
        };
        if quick {
            settings.tol_gap_abs = QUICK_TOL_GAP;
            settings.tol_gap_rel = QUICK_TOL_GAP;
            settings.tol_feas = 1e-7;
        }
        if attempt >= 1 {
            settings.static_regularization_constant = 1e-7;
            settings.max_iter = max_iter;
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
        tracing::debug!(
            n = p.n,
            m = a.m,
            nnz_a = a.nzval.len(),
            nnz_p = p.nzval.len(),
            iters = s.info.iterations,
            ms = s.info.solve_time * 1e3,
            ?status,
            "clarabel"
        );
        solver = Some(s);
        if !is_numerical_failure(status) {
            break;
        }
    }
    let solver = solver.expect("at least one attempt");
    let sol = solver.solution;
    Some((sol.status, ClarabelSolution { x: sol.x, z: sol.z }))
}

pub(crate) fn solve_once(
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
    let Some((status, sol)) = clarabel_solve(p, q, &a, &b, &cones, setup.quick) else {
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
pub(crate) fn to_csc<'r>(
    n: usize,
    rows: impl Iterator<Item = &'r Row>,
) -> (CscMatrix<f64>, Vec<f64>) {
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
