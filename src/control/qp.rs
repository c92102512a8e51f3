//! A small dense QP solver for the MPC's condensed ΔU problem.
//!
//! `min ½xᵀMx + qᵀx  s.t.  Ax ≤ b` with `M` positive definite: the dual
//! active-set method of Goldfarb & Idnani (1983), as in `quadprog`. It starts
//! from the unconstrained minimum and adds the most violated constraint until
//! none is left, dropping constraints whose multiplier would turn negative.
//! Every iterate is dual feasible, so the method needs no feasible start and
//! it proves infeasibility when a violated constraint cannot be reached.
//!
//! Why this and not Clarabel or Hildreth's procedure: for 9 variables and 36
//! rows one interior-point solve costs tens of microseconds (see
//! `docs/benchmarks.md`), and Hildreth's dual coordinate ascent converges only
//! linearly (no exact KKT point in finitely many steps). Here the iteration
//! count is the number of constraints that become active — usually 0 to 3 in
//! tracking — and each iteration is O(n²). No warm start is needed: the cold
//! start *is* the unconstrained optimum, which is the usual answer.
//!
//! The active set is kept as a thin QR factorization of `L⁻¹N` (M = LLᵀ, N the
//! active normals), rebuilt by modified Gram–Schmidt with reorthogonalization
//! when a constraint is dropped; with n ≤ a few dozen that is cheaper than
//! Givens updates and just as accurate.

// Index loops mirror the matrix algebra they implement.
#![allow(clippy::needless_range_loop)]

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum QpStatus {
    /// Optimal to round-off: KKT conditions hold.
    Solved,
    /// No point satisfies the constraints.
    Infeasible,
    /// Gave up after the iteration cap (degenerate cycling).
    MaxIterations,
    /// The Hessian is not positive definite or the data are not finite.
    NumericalError,
}

impl QpStatus {
    pub fn is_solved(self) -> bool {
        self == QpStatus::Solved
    }
}

/// The dense dual active-set solver with its workspace (no allocation per solve).
#[derive(Debug, Clone)]
pub struct DenseQp {
    n: usize,
    /// Cholesky factor of M, row-major lower triangle (n × n).
    l: Vec<f64>,
    factored: bool,
    /// Active constraints (row indices of A).
    active: Vec<usize>,
    /// Their multipliers.
    mult: Vec<f64>,
    /// L⁻¹·nᵢ for each active constraint (n each, normals nᵢ = −aᵢ).
    w_cols: Vec<f64>,
    /// Orthonormal columns Q1 of the thin QR of L⁻¹N (n each).
    q_cols: Vec<f64>,
    /// R, k × k upper triangular, stored with stride n.
    r: Vec<f64>,
    // Scratch vectors, n each.
    w: Vec<f64>,
    d: Vec<f64>,
    z: Vec<f64>,
    rr: Vec<f64>,
    tmp: Vec<f64>,
    /// Multipliers of all rows after the last solve (0 for inactive rows).
    lambda: Vec<f64>,
    /// Cap on the iterations of one solve.
    pub max_iterations: usize,
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpOutcome {
    pub status: QpStatus,
    /// Active-set changes (adds plus drops).
    pub iterations: usize,
}

impl DenseQp {
    /// A solver for `n` variables.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            l: vec![0.0; n * n],
            factored: false,
            active: Vec::with_capacity(n),
            mult: Vec::with_capacity(n),
            w_cols: vec![0.0; n * n],
            q_cols: vec![0.0; n * n],
            r: vec![0.0; n * n],
            w: vec![0.0; n],
            d: vec![0.0; n],
            z: vec![0.0; n],
            rr: vec![0.0; n],
            tmp: vec![0.0; n],
            lambda: Vec::new(),
            max_iterations: 0,
        }
    }

    pub fn dimension(&self) -> usize {
        self.n
    }

    /// Factor the Hessian `m` (row-major n × n, symmetric). Returns false
    /// (and leaves the solver unusable until the next factor) when `m` is not
    /// positive definite.
    pub fn factor(&mut self, m: &[f64]) -> bool {
        let n = self.n;
        self.factored = false;
        if m.len() != n * n || m.iter().any(|v| !v.is_finite()) {
            return false;
        }
        for i in 0..n {
            for j in 0..=i {
                let mut s = m[i * n + j];
                for k in 0..j {
                    s -= self.l[i * n + k] * self.l[j * n + k];
                }
                if i == j {
                    if s <= 1e-14 * m[i * n + i].abs().max(f64::MIN_POSITIVE) || s <= 0.0 {
                        return false;
                    }
                    self.l[i * n + i] = s.sqrt();
                } else {
                    self.l[i * n + j] = s / self.l[j * n + j];
                }
            }
            for j in (i + 1)..n {
                self.l[i * n + j] = 0.0;
            }
        }
        self.factored = true;
        true
    }

    /// Solve L·y = v in place.
    fn forward(&self, v: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            let mut s = v[i];
            for k in 0..i {
                s -= self.l[i * n + k] * v[k];
            }
            v[i] = s / self.l[i * n + i];
        }
    }

    /// Solve Lᵀ·y = v in place.
    fn backward(&self, v: &mut [f64]) {
        let n = self.n;
        for i in (0..n).rev() {
            let mut s = v[i];
            for k in (i + 1)..n {
                s -= self.l[k * n + i] * v[k];
            }
            v[i] = s / self.l[i * n + i];
        }
    }

    /// The unconstrained minimizer −M⁻¹q into `x`.
    pub fn unconstrained(&self, q: &[f64], x: &mut [f64]) -> bool {
        if !self.factored {
            return false;
        }
        for (xi, qi) in x.iter_mut().zip(q) {
            *xi = -qi;
        }
        self.forward(x);
        self.backward(x);
        true
    }

    /// Multipliers of every constraint row from the last solve (length m).
    pub fn multipliers(&self) -> &[f64] {
        &self.lambda
    }

    /// Rebuild Q1, R from the stored `w_cols` of the active set.
    fn refactor_active(&mut self) {
        let n = self.n;
        let k = self.active.len();
        for j in 0..k {
            // Column j of L⁻¹N, orthogonalized against the previous ones twice.
            let (done, rest) = self.q_cols.split_at_mut(j * n);
            let col = &mut rest[..n];
            col.copy_from_slice(&self.w_cols[j * n..(j + 1) * n]);
            for i in 0..n {
                self.r[i * n + j] = 0.0;
            }
            for _pass in 0..2 {
                for i in 0..j {
                    let qi = &done[i * n..(i + 1) * n];
                    let c: f64 = qi.iter().zip(col.iter()).map(|(a, b)| a * b).sum();
                    self.r[i * n + j] += c;
                    for (x, y) in col.iter_mut().zip(qi) {
                        *x -= c * y;
                    }
                }
            }
            let rho = col.iter().map(|v| v * v).sum::<f64>().sqrt();
            self.r[j * n + j] = rho;
            if rho > 0.0 {
                for x in col.iter_mut() {
                    *x /= rho;
                }
            }
        }
    }

    /// For normal `np`: w = L⁻¹np, d = Q1ᵀw, z = L⁻ᵀ(w − Q1d) (primal step
    /// direction) and rr = R⁻¹d (change of the active multipliers).
    fn directions(&mut self, np: &[f64]) {
        let n = self.n;
        let k = self.active.len();
        self.w.copy_from_slice(np);
        let mut w = std::mem::take(&mut self.w);
        self.forward(&mut w);
        self.tmp.copy_from_slice(&w);
        for j in 0..k {
            self.d[j] = 0.0;
        }
        for _pass in 0..2 {
            for j in 0..k {
                let qj = &self.q_cols[j * n..(j + 1) * n];
                let c: f64 = qj.iter().zip(self.tmp.iter()).map(|(a, b)| a * b).sum();
                self.d[j] += c;
                for (x, y) in self.tmp.iter_mut().zip(qj) {
                    *x -= c * y;
                }
            }
        }
        self.z.copy_from_slice(&self.tmp);
        let mut z = std::mem::take(&mut self.z);
        self.backward(&mut z);
        self.z = z;
        self.w = w;
        for i in (0..k).rev() {
            let mut s = self.d[i];
            for j in (i + 1)..k {
                s -= self.r[i * n + j] * self.rr[j];
            }
            self.rr[i] = s / self.r[i * n + i];
        }
    }

    fn drop_active(&mut self, j: usize) {
        let n = self.n;
        let k = self.active.len();
        self.active.remove(j);
        self.mult.remove(j);
        self.w_cols.copy_within((j + 1) * n..k * n, j * n);
        self.refactor_active();
    }

    /// Solve with the factored Hessian: `q` (n), `a` (m × n row-major), `b` (m).
    /// `x` receives the solution (or the last iterate when not solved).
    pub fn solve(&mut self, q: &[f64], a: &[f64], b: &[f64], x: &mut [f64]) -> QpOutcome {
        let n = self.n;
        let m = b.len();
        self.lambda.clear();
        self.lambda.resize(m, 0.0);
        self.active.clear();
        self.mult.clear();
        let fail = |status| QpOutcome {
            status,
            iterations: 0,
        };
        if !self.factored
            || q.len() != n
            || a.len() != m * n
            || x.len() != n
            || q.iter().chain(a).chain(b).any(|v| !v.is_finite())
        {
            return fail(QpStatus::NumericalError);
        }
        self.unconstrained(q, x);
        let cap = if self.max_iterations > 0 {
            self.max_iterations
        } else {
            10 * (n + m)
        };
        let mut iterations = 0;
        let mut np = vec![0.0; n];
        // Row scale for the violation test, so that the tolerance is relative.
        let slack = |x: &[f64], i: usize| -> f64 {
            let row = &a[i * n..(i + 1) * n];
            b[i] - row.iter().zip(x).map(|(r, v)| r * v).sum::<f64>()
        };
        let tol = |i: usize| -> f64 {
            let row = &a[i * n..(i + 1) * n];
            let scale = row.iter().map(|v| v.abs()).fold(0.0, f64::max);
            1e-12 * (1.0 + b[i].abs() + scale)
        };
        loop {
            // Step 1: the most violated constraint (relative to its row norm).
            let mut p = usize::MAX;
            let mut worst = 0.0;
            for i in 0..m {
                if self.active.contains(&i) {
                    continue;
                }
                let s = slack(x, i);
                if s < -tol(i) {
                    let row = &a[i * n..(i + 1) * n];
                    let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
                    let v = s / norm;
                    if v < worst {
                        worst = v;
                        p = i;
                    }
                }
            }
            if p == usize::MAX {
                for (j, &i) in self.active.iter().enumerate() {
                    self.lambda[i] = self.mult[j];
                }
                return QpOutcome {
                    status: QpStatus::Solved,
                    iterations,
                };
            }
            for (v, r) in np.iter_mut().zip(&a[p * n..(p + 1) * n]) {
                *v = -r;
            }
            let mut u_plus = 0.0;
            // Step 2: move toward satisfying constraint p.
            loop {
                iterations += 1;
                if iterations > cap {
                    return QpOutcome {
                        status: QpStatus::MaxIterations,
                        iterations,
                    };
                }
                self.directions(&np);
                let k = self.active.len();
                let mut t1 = f64::INFINITY;
                let mut kdrop = usize::MAX;
                for j in 0..k {
                    if self.rr[j] > 1e-14 {
                        let t = self.mult[j] / self.rr[j];
                        if t < t1 {
                            t1 = t;
                            kdrop = j;
                        }
                    }
                }
                let zn: f64 = self.z.iter().zip(&np).map(|(a, b)| a * b).sum();
                let wn: f64 = self.w.iter().map(|v| v * v).sum();
                let s_p = slack(x, p);
                // z is (numerically) zero when np lies in the span of the
                // active normals: only a partial step (a drop) is possible.
                let t2 = if zn > 1e-13 * wn.max(1e-300) {
                    -s_p / zn
                } else {
                    f64::INFINITY
                };
                let t = t1.min(t2);
                if !t.is_finite() {
                    return QpOutcome {
                        status: QpStatus::Infeasible,
                        iterations,
                    };
                }
                for j in 0..k {
                    self.mult[j] -= t * self.rr[j];
                }
                u_plus += t;
                if t2.is_infinite() {
                    self.drop_active(kdrop);
                    continue;
                }
                for (xi, zi) in x.iter_mut().zip(&self.z) {
                    *xi += t * zi;
                }
                if t2 <= t1 {
                    // Full step: p becomes active.
                    let k = self.active.len();
                    self.active.push(p);
                    self.mult.push(u_plus);
                    self.w_cols[k * n..(k + 1) * n].copy_from_slice(&self.w);
                    self.refactor_active();
                    break;
                }
                self.drop_active(kdrop);
            }
        }
    }
}

/// Solve the same problem with Clarabel (interior point); used as the
/// reference in tests and benches. `m_dense` row-major n × n.
pub fn solve_clarabel(
    m_dense: &[f64],
    q: &[f64],
    a: &[f64],
    b: &[f64],
) -> Result<Vec<f64>, QpStatus> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    };
    let n = q.len();
    let m = b.len();
    let p = dense_to_csc(n, n, |i, j| if i <= j { m_dense[i * n + j] } else { 0.0 });
    let am = dense_to_csc(m, n, |i, j| a[i * n + j]);
    let cones = [NonnegativeConeT(m)];
    let settings = DefaultSettings {
        verbose: false,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
        ..DefaultSettings::default()
    };
    let p: CscMatrix<f64> = p;
    let mut solver = DefaultSolver::new(&p, q, &am, b, &cones, settings)
        .map_err(|_| QpStatus::NumericalError)?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(solver.solution.x.clone()),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            Err(QpStatus::Infeasible)
        }
        SolverStatus::MaxIterations | SolverStatus::MaxTime => Err(QpStatus::MaxIterations),
        _ => Err(QpStatus::NumericalError),
    }
}

/// A dense matrix (given by element) as Clarabel CSC, zeros dropped.
pub fn dense_to_csc(
    rows: usize,
    cols: usize,
    at: impl Fn(usize, usize) -> f64,
) -> clarabel::algebra::CscMatrix<f64> {
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..cols {
        for i in 0..rows {
            let v = at(i, j);
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    clarabel::algebra::CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matvec(a: &[f64], x: &[f64], m: usize) -> Vec<f64> {
        let n = x.len();
        (0..m)
            .map(|i| (0..n).map(|j| a[i * n + j] * x[j]).sum())
            .collect()
    }

    /// A random SPD matrix and constraints from a simple LCG (deterministic).
    fn problem(seed: u64, n: usize, m: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let g: Vec<f64> = (0..n * n).map(|_| rnd()).collect();
        let mut hm = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                hm[i * n + j] = (0..n).map(|k| g[k * n + i] * g[k * n + j]).sum::<f64>()
                    + if i == j { 0.1 } else { 0.0 };
            }
        }
        let q: Vec<f64> = (0..n).map(|_| 3.0 * rnd()).collect();
        let a: Vec<f64> = (0..m * n).map(|_| rnd()).collect();
        let b: Vec<f64> = (0..m).map(|_| 0.2 + 0.5 * rnd().abs()).collect();
        (hm, q, a, b)
    }

    /// KKT residuals: stationarity, primal and dual feasibility, complementarity.
    fn kkt(hm: &[f64], q: &[f64], a: &[f64], b: &[f64], x: &[f64], lam: &[f64]) -> f64 {
        let n = q.len();
        let m = b.len();
        let mx = matvec(hm, x, n);
        let mut worst: f64 = 0.0;
        for j in 0..n {
            let atl: f64 = (0..m).map(|i| a[i * n + j] * lam[i]).sum();
            worst = worst.max((mx[j] + q[j] + atl).abs());
        }
        let ax = matvec(a, x, m);
        for i in 0..m {
            worst = worst.max((ax[i] - b[i]).max(0.0));
            worst = worst.max((-lam[i]).max(0.0));
            worst = worst.max((lam[i] * (b[i] - ax[i])).abs());
        }
        worst
    }

    #[test]
    fn random_problems_satisfy_kkt_and_match_clarabel() {
        for seed in 0..40 {
            let (hm, q, a, b) = problem(seed, 9, 36);
            let mut qp = DenseQp::new(9);
            assert!(qp.factor(&hm));
            let mut x = vec![0.0; 9];
            let out = qp.solve(&q, &a, &b, &mut x);
            assert_eq!(out.status, QpStatus::Solved, "seed {seed}");
            let res = kkt(&hm, &q, &a, &b, &x, qp.multipliers());
            assert!(res < 1e-8, "seed {seed}: KKT residual {res}");
            let xc = solve_clarabel(&hm, &q, &a, &b).unwrap();
            let diff = x
                .iter()
                .zip(&xc)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(diff < 1e-6, "seed {seed}: differs from Clarabel by {diff}");
        }
    }

    #[test]
    fn unconstrained_when_nothing_binds() {
        let hm = [2.0, 0.0, 0.0, 4.0];
        let q = [-2.0, -4.0];
        let a = [1.0, 0.0, 0.0, 1.0];
        let b = [10.0, 10.0];
        let mut qp = DenseQp::new(2);
        assert!(qp.factor(&hm));
        let mut x = [0.0; 2];
        let out = qp.solve(&q, &a, &b, &mut x);
        assert_eq!(out.status, QpStatus::Solved);
        assert_eq!(out.iterations, 0);
        assert!((x[0] - 1.0).abs() < 1e-15 && (x[1] - 1.0).abs() < 1e-15);
        // Now bind x0 ≤ 0.25: x = (0.25, 1) with multiplier 2·(1 − 0.25) = 1.5.
        let b = [0.25, 10.0];
        let out = qp.solve(&q, &a, &b, &mut x);
        assert_eq!(out.status, QpStatus::Solved);
        assert!((x[0] - 0.25).abs() < 1e-14 && (x[1] - 1.0).abs() < 1e-14);
        assert!((qp.multipliers()[0] - 1.5).abs() < 1e-12);
    }

    #[test]
    fn infeasible_and_bad_data_are_reported() {
        let hm = [1.0, 0.0, 0.0, 1.0];
        let q = [0.0, 0.0];
        // x0 ≤ −1 and −x0 ≤ −1 (x0 ≥ 1): empty.
        let a = [1.0, 0.0, -1.0, 0.0];
        let b = [-1.0, -1.0];
        let mut qp = DenseQp::new(2);
        assert!(qp.factor(&hm));
        let mut x = [0.0; 2];
        assert_eq!(qp.solve(&q, &a, &b, &mut x).status, QpStatus::Infeasible);
        assert_eq!(
            qp.solve(&[f64::NAN, 0.0], &a, &b, &mut x).status,
            QpStatus::NumericalError
        );
        assert!(
            !qp.factor(&[1.0, 2.0, 2.0, 1.0]),
            "indefinite Hessian accepted"
        );
        assert_eq!(
            qp.solve(&q, &a, &b, &mut x).status,
            QpStatus::NumericalError
        );
    }

    #[test]
    fn degenerate_duplicate_rows_still_solve() {
        // The same bound three times and a redundant sum row.
        let hm = [1.0, 0.0, 0.0, 1.0];
        let q = [-3.0, -3.0];
        let a = [1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0];
        let b = [1.0, 1.0, 1.0, 2.0, 1.0];
        let mut qp = DenseQp::new(2);
        assert!(qp.factor(&hm));
        let mut x = [0.0; 2];
        let out = qp.solve(&q, &a, &b, &mut x);
        assert_eq!(out.status, QpStatus::Solved);
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12);
        assert!(kkt(&hm, &q, &a, &b, &x, qp.multipliers()) < 1e-10);
    }
}
