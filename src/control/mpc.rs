//! The augmented (velocity-form) MPC of seed §2.3, for any linear model.
//!
//! Continuous model `ẋ = A x + B u, y = C x`, discretized with a zero-order
//! hold at `dt` to `(A_d, B_d)`. The augmented state `x_a = [Δx; y]` (seed
//! eq. 27) embeds an integrator: the model is driven by `Δu`, so a constant
//! disturbance cancels in `Δx` and the steady-state error vanishes.
//!
//! ```text
//! x_a(k+1) = [A_d 0; C A_d I] x_a(k) + [B_d; C B_d] Δu(k),   y = [0 I] x_a
//! Y = P x_a(k) + H ΔU      (seed eq. 29; Y over ny steps, ΔU over nu moves)
//! J = (Rs − Y)ᵀ Q̄ (Rs − Y) + ΔUᵀ W̄ ΔU = ½ ΔUᵀ M ΔU + ΔUᵀ F + const
//! M = 2 (Hᵀ Q̄ H + W̄),   F = −2 Hᵀ Q̄ (Rs − P x_a)
//! ```
//!
//! Q̄ repeats the output weights `q` over the horizon (the seed writes Q = I;
//! unequal units — metres against radians — need real weights), W̄ repeats
//! the move weights `w`. An output may be weighted over fewer steps than
//! `ny` ([`AugmentedMpc::with_output_horizons`]): its weight is zero beyond
//! its own horizon, so decoupled axes can look ahead as far as each needs
//! (the attitude loop's slow yaw axis further than roll and pitch). The seed prints `F = 2Hᵀ(Rs − Px)`; with its own
//! `+ΔUᵀF` that sign would drive the output away from the reference, so the
//! minus sign here is the correct gradient.
//!
//! Constraints (seed eq. 32) on the moves and on the inputs they add up to,
//! with `u(k−1)` the input in force:
//!
//! ```text
//! [−C2; C2; −I; I] ΔU ≤ [−U_min + C1 u(k−1); U_max − C1 u(k−1); −ΔU_min; ΔU_max]
//! ```
//!
//! `C1` stacks identities, `C2` is the block lower-triangular matrix of
//! identities (cumulative sum). Bounds may differ per step of the control
//! horizon (the controller shifts them by its feed-forward).

// Index loops mirror the matrix algebra they implement.
#![allow(clippy::needless_range_loop)]

use super::qp::{DenseQp, QpStatus};
use nalgebra::{DMatrix, DVector};

/// Why an MPC could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    #[error("model dimensions disagree: {0}")]
    Dimensions(&'static str),
    #[error("horizons must satisfy 1 ≤ nu ≤ ny (got ny = {ny}, nu = {nu})")]
    Horizon { ny: usize, nu: usize },
    #[error("an output's horizon must be ≥ 1 and ≤ ny = {ny} (got {horizon})")]
    OutputHorizon { horizon: usize, ny: usize },
    #[error("sample time must be finite and > 0 (got {0})")]
    SampleTime(f64),
    #[error("weights must be finite, output weights ≥ 0 and move weights > 0: {0}")]
    Weights(&'static str),
    #[error("the MPC Hessian is not positive definite")]
    Hessian,
}

/// Per-step bounds over the control horizon, each `nu × m` (row i = step k+i).
#[derive(Debug, Clone, PartialEq)]
pub struct MoveBounds {
    pub u_min: DMatrix<f64>,
    pub u_max: DMatrix<f64>,
    pub du_min: DMatrix<f64>,
    pub du_max: DMatrix<f64>,
}

impl MoveBounds {
    /// The same bounds at every step.
    pub fn uniform(
        nu: usize,
        u_min: &[f64],
        u_max: &[f64],
        du_min: &[f64],
        du_max: &[f64],
    ) -> Self {
        let m = u_min.len();
        let rep = |v: &[f64]| DMatrix::from_fn(nu, m, |_, j| v[j]);
        Self {
            u_min: rep(u_min),
            u_max: rep(u_max),
            du_min: rep(du_min),
            du_max: rep(du_max),
        }
    }

    /// Bounds on the correction added to a feed-forward that moves: at step
    /// i the total `ff[i] + u` stays in `[lo, hi]` and its move within
    /// `±dmax`, the feed-forward's own change (from `prev_ff`, what the last
    /// applied total had) eating into the move bound.
    pub fn around_feedforward(
        lo: [f64; 3],
        hi: [f64; 3],
        dmax: [f64; 3],
        mut prev_ff: [f64; 3],
        ff: impl ExactSizeIterator<Item = [f64; 3]>,
    ) -> Self {
        let nu = ff.len();
        let mut b = Self {
            u_min: DMatrix::zeros(nu, 3),
            u_max: DMatrix::zeros(nu, 3),
            du_min: DMatrix::zeros(nu, 3),
            du_max: DMatrix::zeros(nu, 3),
        };
        for (i, u) in ff.enumerate() {
            for k in 0..3 {
                b.u_min[(i, k)] = lo[k] - u[k];
                b.u_max[(i, k)] = hi[k] - u[k];
                let dff = u[k] - prev_ff[k];
                b.du_min[(i, k)] = -dmax[k] - dff;
                b.du_max[(i, k)] = dmax[k] - dff;
            }
            prev_ff = u;
        }
        b
    }
}

/// One MPC solve.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcStep {
    /// The first move Δu(k) actually to apply (the QP's, or the fallback's).
    pub du: DVector<f64>,
    /// The whole ΔU the QP returned (the unconstrained one on fallback).
    pub du_all: DVector<f64>,
    pub status: QpStatus,
    pub iterations: usize,
    /// The QP failed and the saturated unconstrained move was used.
    pub fallback: bool,
}

/// A velocity-form MPC with its prediction matrices and QP.
#[derive(Debug, Clone)]
pub struct AugmentedMpc {
    pub nx: usize,
    pub nu_in: usize,
    pub ny_out: usize,
    pub ny: usize,
    pub nu: usize,
    pub dt: f64,
    a_c: DMatrix<f64>,
    c: DMatrix<f64>,
    /// ∫₀^dt e^{Aτ} dτ, so that B_d = Γ·B for any B (the LPV rebuild).
    gamma: DMatrix<f64>,
    a_d: DMatrix<f64>,
    b_d: DMatrix<f64>,
    /// C_a·A_aⁱ for i = 0..=ny.
    ca_pow: Vec<DMatrix<f64>>,
    p: DMatrix<f64>,
    h: DMatrix<f64>,
    q_w: Vec<f64>,
    /// Steps over which each output is weighted (`ny` unless set).
    out_ny: Vec<usize>,
    w_w: Vec<f64>,
    /// M row-major.
    hessian: Vec<f64>,
    /// 2 Hᵀ Q̄ (nvar × ny·q) and its product with P (nvar × na).
    g: DMatrix<f64>,
    gp: DMatrix<f64>,
    /// Constraint matrix of eq. 32, row-major (4·nvar × nvar).
    a_ineq: Vec<f64>,
    qp: DenseQp,
    /// The last problem: gradient, right-hand side, solution.
    last_f: Vec<f64>,
    last_b: Vec<f64>,
    last_x: Vec<f64>,
}

/// e^{A dt} and ∫₀^dt e^{Aτ}dτ by the block exponential of [[A, I], [0, 0]]·dt
/// (Taylor series; exact for the nilpotent double integrators used here and
/// accurate for any ‖A dt‖ ≲ 1).
pub fn discretize(a: &DMatrix<f64>, dt: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let mut phi = DMatrix::identity(n, n);
    let mut gamma = DMatrix::identity(n, n) * dt;
    let mut term = DMatrix::identity(n, n);
    for k in 1..30 {
        term = &term * a * (dt / k as f64);
        phi += &term;
        gamma += &term * (dt / (k + 1) as f64);
        if term.amax() < 1e-18 {
            break;
        }
    }
    (phi, gamma)
}

impl AugmentedMpc {
    /// Build from the continuous model `(A, B, C)` sampled at `dt`, with
    /// horizons `ny ≥ nu ≥ 1`, output weights `q` (one per output) and move
    /// weights `w` (one per input).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        a: DMatrix<f64>,
        b: &DMatrix<f64>,
        c: DMatrix<f64>,
        dt: f64,
        ny: usize,
        nu: usize,
        q: &[f64],
        w: &[f64],
    ) -> Result<Self, MpcError> {
        let nx = a.nrows();
        if a.ncols() != nx || b.nrows() != nx || c.ncols() != nx {
            return Err(MpcError::Dimensions("A must be n×n, B n×m, C q×n"));
        }
        let (m, qo) = (b.ncols(), c.nrows());
        if q.len() != qo || w.len() != m {
            return Err(MpcError::Dimensions(
                "one output weight per output, one move weight per input",
            ));
        }
        if nu == 0 || nu > ny {
            return Err(MpcError::Horizon { ny, nu });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(MpcError::SampleTime(dt));
        }
        if q.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(MpcError::Weights("output weights"));
        }
        if w.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(MpcError::Weights("move weights"));
        }
        let (a_d, gamma) = discretize(&a, dt);
        let nvar = nu * m;
        // Constraint matrix rows: −C2, C2, −I, I.
        let mut a_ineq = vec![0.0; 4 * nvar * nvar];
        for i in 0..nu {
            for j in 0..=i {
                for r in 0..m {
                    let (row, col) = (i * m + r, j * m + r);
                    a_ineq[row * nvar + col] = -1.0;
                    a_ineq[(nvar + row) * nvar + col] = 1.0;
                }
            }
        }
        for k in 0..nvar {
            a_ineq[(2 * nvar + k) * nvar + k] = -1.0;
            a_ineq[(3 * nvar + k) * nvar + k] = 1.0;
        }
        let mut mpc = Self {
            nx,
            nu_in: m,
            ny_out: qo,
            ny,
            nu,
            dt,
            a_c: a,
            c,
            gamma,
            a_d,
            b_d: DMatrix::zeros(nx, m),
            ca_pow: Vec::new(),
            p: DMatrix::zeros(ny * qo, nx + qo),
            h: DMatrix::zeros(ny * qo, nvar),
            q_w: q.to_vec(),
            out_ny: vec![ny; qo],
            w_w: w.to_vec(),
            hessian: vec![0.0; nvar * nvar],
            g: DMatrix::zeros(nvar, ny * qo),
            gp: DMatrix::zeros(nvar, nx + qo),
            a_ineq,
            qp: DenseQp::new(nvar),
            last_f: vec![0.0; nvar],
            last_b: vec![0.0; 4 * nvar],
            last_x: vec![0.0; nvar],
        };
        mpc.rebuild_powers();
        mpc.set_input_matrix(b)?;
        Ok(mpc)
    }

    /// Rebuild from a new continuous model `(A, B)` (C, the horizons and
    /// the weights stay): the LPV step of a model whose A varies, as the
    /// position loop's thrust-vector Jacobian about the plan does.
    pub fn set_model(&mut self, a: DMatrix<f64>, b: &DMatrix<f64>) -> Result<(), MpcError> {
        if a.nrows() != self.nx || a.ncols() != self.nx {
            return Err(MpcError::Dimensions("A must be n×n"));
        }
        let (a_d, gamma) = discretize(&a, self.dt);
        self.a_c = a;
        self.a_d = a_d;
        self.gamma = gamma;
        self.rebuild_powers();
        self.set_input_matrix(b)
    }

    /// C_a·A_aⁱ (i = 0..=ny) and P from A_d and C.
    fn rebuild_powers(&mut self) {
        let (nx, qo, ny) = (self.nx, self.ny_out, self.ny);
        let na = nx + qo;
        // A_a and C_a, then C_a·A_aⁱ.
        let mut a_a = DMatrix::zeros(na, na);
        a_a.view_mut((0, 0), (nx, nx)).copy_from(&self.a_d);
        a_a.view_mut((nx, 0), (qo, nx))
            .copy_from(&(&self.c * &self.a_d));
        a_a.view_mut((nx, nx), (qo, qo)).fill_with_identity();
        let mut c_a = DMatrix::zeros(qo, na);
        c_a.view_mut((0, nx), (qo, qo)).fill_with_identity();
        self.ca_pow.clear();
        self.ca_pow.push(c_a);
        for i in 0..ny {
            let next = &self.ca_pow[i] * &a_a;
            self.ca_pow.push(next);
        }
        for i in 0..ny {
            self.p
                .view_mut((i * qo, 0), (qo, na))
                .copy_from(&self.ca_pow[i + 1]);
        }
    }

    /// Weight output `j` over its first `horizons[j]` predicted steps only
    /// (each in `1..=ny`); the model and its prediction matrices keep `ny`.
    pub fn with_output_horizons(mut self, horizons: &[usize]) -> Result<Self, MpcError> {
        if horizons.len() != self.ny_out {
            return Err(MpcError::Dimensions("one horizon per output"));
        }
        if let Some(&h) = horizons.iter().find(|h| **h == 0 || **h > self.ny) {
            return Err(MpcError::OutputHorizon {
                horizon: h,
                ny: self.ny,
            });
        }
        self.out_ny = horizons.to_vec();
        self.rebuild_gains()?;
        Ok(self)
    }

    /// Steps over which each output is weighted.
    pub fn output_horizons(&self) -> &[usize] {
        &self.out_ny
    }

    /// The weight of row `k` of Y (step `k / q`, output `k % q`).
    fn output_weight(&self, k: usize) -> f64 {
        let (step, j) = (k / self.ny_out, k % self.ny_out);
        if step < self.out_ny[j] {
            self.q_w[j]
        } else {
            0.0
        }
    }

    /// Rebuild everything that depends on B (the LPV step): B_d, H, M, its
    /// factor and the gradient map. A and C, hence P, stay.
    pub fn set_input_matrix(&mut self, b: &DMatrix<f64>) -> Result<(), MpcError> {
        if b.nrows() != self.nx || b.ncols() != self.nu_in {
            return Err(MpcError::Dimensions("B must be n×m"));
        }
        self.b_d = &self.gamma * b;
        self.rebuild_gains()
    }

    /// H, the gradient map and M (and its factor) from B_d and the weights.
    fn rebuild_gains(&mut self) -> Result<(), MpcError> {
        let (nx, m, qo, ny, nu) = (self.nx, self.nu_in, self.ny_out, self.ny, self.nu);
        let na = nx + qo;
        let mut b_a = DMatrix::zeros(na, m);
        b_a.view_mut((0, 0), (nx, m)).copy_from(&self.b_d);
        b_a.view_mut((nx, 0), (qo, m))
            .copy_from(&(&self.c * &self.b_d));
        // Markov blocks C_a A_aⁱ B_a, i = 0..ny−1; H is block lower Toeplitz.
        for i in 0..ny {
            let blk = &self.ca_pow[i] * &b_a;
            for j in 0..nu {
                if i + j < ny {
                    self.h
                        .view_mut(((i + j) * qo, j * m), (qo, m))
                        .copy_from(&blk);
                }
            }
        }
        let nvar = nu * m;
        // g = 2 Hᵀ Q̄.
        for r in 0..nvar {
            for k in 0..ny * qo {
                let q = self.output_weight(k);
                self.g[(r, k)] = 2.0 * self.h[(k, r)] * q;
            }
        }
        // Rows weighted zero (an output past its own horizon) add nothing:
        // leave them out of the products.
        let rows: Vec<usize> = (0..ny * qo)
            .filter(|&k| self.output_weight(k) != 0.0)
            .collect();
        let ghh = if rows.len() == ny * qo {
            self.gp = &self.g * &self.p;
            &self.g * &self.h
        } else {
            let g = self.g.select_columns(&rows);
            self.gp = &g * self.p.select_rows(&rows);
            g * self.h.select_rows(&rows)
        };
        for i in 0..nvar {
            for j in 0..nvar {
                let mut v = 0.5 * (ghh[(i, j)] + ghh[(j, i)]);
                if i == j {
                    v += 2.0 * self.w_w[i % m];
                }
                self.hessian[i * nvar + j] = v;
            }
        }
        if self.qp.factor(&self.hessian) {
            Ok(())
        } else {
            Err(MpcError::Hessian)
        }
    }

    /// Number of QP variables (nu·m).
    pub fn n_vars(&self) -> usize {
        self.nu * self.nu_in
    }

    /// Number of inequality rows (4·nu·m).
    pub fn n_rows(&self) -> usize {
        4 * self.n_vars()
    }

    pub fn a_d(&self) -> &DMatrix<f64> {
        &self.a_d
    }
    pub fn b_d(&self) -> &DMatrix<f64> {
        &self.b_d
    }
    pub fn a_continuous(&self) -> &DMatrix<f64> {
        &self.a_c
    }
    /// Prediction matrices P (ny·q × n+q) and H (ny·q × nu·m).
    pub fn p(&self) -> &DMatrix<f64> {
        &self.p
    }
    pub fn h(&self) -> &DMatrix<f64> {
        &self.h
    }
    /// M row-major.
    pub fn hessian(&self) -> &[f64] {
        &self.hessian
    }
    /// The inequality matrix of eq. 32, row-major.
    pub fn constraint_matrix(&self) -> &[f64] {
        &self.a_ineq
    }

    /// F = −2HᵀQ̄(Rs − P x_a) = −g·Rs + gp·x_a.
    pub fn gradient(&self, x_a: &[f64], rs: Option<&[f64]>, f: &mut [f64]) {
        let nvar = self.n_vars();
        let na = self.nx + self.ny_out;
        for (i, fi) in f.iter_mut().enumerate().take(nvar) {
            let mut s = 0.0;
            for k in 0..na {
                s += self.gp[(i, k)] * x_a[k];
            }
            if let Some(rs) = rs {
                for (k, r) in rs.iter().enumerate() {
                    s -= self.g[(i, k)] * r;
                }
            }
            *fi = s;
        }
    }

    /// The right-hand side of eq. 32 for `u_prev` and `bounds`.
    pub fn rhs(&self, u_prev: &[f64], bounds: &MoveBounds, b: &mut [f64]) {
        let (m, nu) = (self.nu_in, self.nu);
        let nvar = nu * m;
        for i in 0..nu {
            for r in 0..m {
                let k = i * m + r;
                b[k] = -bounds.u_min[(i, r)] + u_prev[r];
                b[nvar + k] = bounds.u_max[(i, r)] - u_prev[r];
                b[2 * nvar + k] = -bounds.du_min[(i, r)];
                b[3 * nvar + k] = bounds.du_max[(i, r)];
            }
        }
    }

    /// Solve for ΔU from the augmented state `x_a` (n+q), the output
    /// reference over the horizon `rs` (ny·q; `None` = zero), the input in
    /// force `u_prev` (m) and the bounds. Never panics: a failed QP gives the
    /// saturated unconstrained move, flagged as fallback.
    pub fn solve(
        &mut self,
        x_a: &[f64],
        rs: Option<&[f64]>,
        u_prev: &[f64],
        bounds: &MoveBounds,
    ) -> MpcStep {
        let m = self.nu_in;
        let mut f = std::mem::take(&mut self.last_f);
        let mut b = std::mem::take(&mut self.last_b);
        let mut x = std::mem::take(&mut self.last_x);
        self.gradient(x_a, rs, &mut f);
        self.rhs(u_prev, bounds, &mut b);
        let out = self.qp.solve(&f, &self.a_ineq, &b, &mut x);
        let mut step = MpcStep {
            du: DVector::zeros(m),
            du_all: DVector::from_column_slice(&x),
            status: out.status,
            iterations: out.iterations,
            fallback: !out.status.is_solved(),
        };
        if out.status.is_solved() {
            step.du.copy_from_slice(&x[..m]);
        } else {
            // Saturated unconstrained move: clip Δu to its first-step bounds,
            // then the input to its bounds (the physical limit wins).
            if !self.qp.unconstrained(&f, &mut x) || x.iter().any(|v| !v.is_finite()) {
                x.iter_mut().for_each(|v| *v = 0.0);
            }
            step.du_all = DVector::from_column_slice(&x);
            for r in 0..m {
                let (dlo, dhi) = (bounds.du_min[(0, r)], bounds.du_max[(0, r)]);
                let (lo, hi) = (bounds.u_min[(0, r)], bounds.u_max[(0, r)]);
                let du = clamp_soft(x[r], dlo, dhi);
                let u = clamp_soft(u_prev[r] + du, lo, hi);
                step.du[r] = u - u_prev[r];
            }
        }
        self.last_f = f;
        self.last_b = b;
        self.last_x = x;
        step
    }

    /// The last problem solved, in the INTERFACES.md export format.
    pub fn last_qp_json(&self, solve_time_s: f64) -> crate::qp_json::QpJson {
        use crate::qp_json::{Cones, Csc, QpJson};
        let nvar = self.n_vars();
        let rows = self.n_rows();
        QpJson {
            n: nvar,
            m: rows,
            p: Csc::from_dense(nvar, nvar, |i, j| self.hessian[i * nvar + j], true),
            q: self.last_f.clone(),
            a: Csc::from_dense(rows, nvar, |i, j| self.a_ineq[i * nvar + j], false),
            b: self.last_b.clone(),
            cones: Cones {
                zero: 0,
                nonneg: rows,
            },
            x: self.last_x.clone(),
            solve_time_s,
        }
    }

    /// The last QP's data (gradient, rhs) for tests and benches.
    pub fn last_problem(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.last_f, &self.last_b, &self.last_x)
    }

    /// Multipliers of the last solve (one per inequality row).
    pub fn multipliers(&self) -> &[f64] {
        self.qp.multipliers()
    }

    /// The unconstrained first move for `x_a`, `rs`: the linear MPC gain
    /// (−[I 0 …]·M⁻¹F), the floor any constrained solve is measured against.
    pub fn unconstrained_move(&mut self, x_a: &[f64], rs: Option<&[f64]>, du: &mut [f64]) {
        let mut f = std::mem::take(&mut self.last_f);
        let mut x = std::mem::take(&mut self.last_x);
        self.gradient(x_a, rs, &mut f);
        self.qp.unconstrained(&f, &mut x);
        du.copy_from_slice(&x[..self.nu_in]);
        self.last_f = f;
        self.last_x = x;
    }
}

/// Clamp that tolerates lo > hi (returns the midpoint then) and NaN bounds.
fn clamp_soft(v: f64, lo: f64, hi: f64) -> f64 {
    if lo <= hi {
        v.clamp(lo, hi)
    } else if lo.is_finite() && hi.is_finite() {
        0.5 * (lo + hi)
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three decoupled double integrators with gains `k` (the shape of both loops).
    fn double_integrators(k: [f64; 3]) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let mut a = DMatrix::zeros(6, 6);
        let mut b = DMatrix::zeros(6, 3);
        let mut c = DMatrix::zeros(3, 6);
        for i in 0..3 {
            a[(i, 3 + i)] = 1.0;
            b[(3 + i, i)] = k[i];
            c[(i, i)] = 1.0;
        }
        (a, b, c)
    }

    fn mpc(k: [f64; 3], dt: f64) -> AugmentedMpc {
        let (a, b, c) = double_integrators(k);
        AugmentedMpc::new(a, &b, c, dt, 20, 3, &[1.0, 2.0, 0.5], &[0.1, 0.2, 0.05]).unwrap()
    }

    #[test]
    fn zoh_discretization_of_a_double_integrator_is_exact() {
        let dt = 0.02;
        let m = mpc([2.0, -3.0, 0.5], dt);
        assert!((m.a_d()[(0, 3)] - dt).abs() < 1e-15);
        assert!((m.b_d()[(0, 0)] - 2.0 * dt * dt / 2.0).abs() < 1e-15);
        assert!((m.b_d()[(4, 1)] + 3.0 * dt).abs() < 1e-15);
    }

    /// A model set after construction (the position loop's thrust axis
    /// about the plan) gives the MPC a fresh build of that model would, and
    /// is not the old one.
    #[test]
    fn a_new_model_rebuilds_what_a_fresh_mpc_has() {
        let (a0, b, c) = double_integrators([1.5, -9.81, -0.625]);
        let mut a = a0.clone();
        // Couple the velocities: ẍ also follows ẏ.
        a[(3, 4)] = 0.7;
        let mut m = AugmentedMpc::new(
            a0,
            &b,
            c.clone(),
            0.02,
            20,
            3,
            &[1.0, 2.0, 0.5],
            &[0.1, 0.2, 0.05],
        )
        .unwrap();
        let before = m.p().clone();
        m.set_model(a.clone(), &b).unwrap();
        let fresh =
            AugmentedMpc::new(a, &b, c, 0.02, 20, 3, &[1.0, 2.0, 0.5], &[0.1, 0.2, 0.05]).unwrap();
        assert!((m.p() - fresh.p()).amax() < 1e-15);
        assert!((m.h() - fresh.h()).amax() < 1e-15);
        assert!((m.a_d() - fresh.a_d()).amax() < 1e-15);
        assert!((m.b_d() - fresh.b_d()).amax() < 1e-15);
        let d = m
            .hessian()
            .iter()
            .zip(fresh.hessian())
            .map(|(x, y)| (x - y).abs());
        assert!(d.fold(0.0, f64::max) < 1e-12);
        assert!((m.p() - before).amax() > 1e-3, "the model did change");
        let bad = DMatrix::zeros(5, 5);
        assert!(m.set_model(bad, &b).is_err());
    }

    /// P and H against stepping the augmented model (eq. 27) by brute force.
    #[test]
    fn prediction_matrices_match_a_brute_force_simulation() {
        let m = mpc([1.5, -9.81, -0.625], 0.02);
        let (nx, q) = (6, 3);
        let na = nx + q;
        // Augmented matrices built directly from eq. 27.
        let ad = m.a_d().clone();
        let bd = m.b_d().clone();
        let c = {
            let mut c = DMatrix::zeros(3, 6);
            for i in 0..3 {
                c[(i, i)] = 1.0;
            }
            c
        };
        let mut aa = DMatrix::zeros(na, na);
        aa.view_mut((0, 0), (nx, nx)).copy_from(&ad);
        aa.view_mut((nx, 0), (q, nx)).copy_from(&(&c * &ad));
        aa.view_mut((nx, nx), (q, q)).fill_with_identity();
        let mut ba = DMatrix::zeros(na, 3);
        ba.view_mut((0, 0), (nx, 3)).copy_from(&bd);
        ba.view_mut((nx, 0), (q, 3)).copy_from(&(&c * &bd));
        let xa0 = DVector::from_fn(na, |i, _| 0.1 * (i as f64 + 1.0).sin());
        let du = DVector::from_fn(9, |i, _| 0.3 * (i as f64 * 0.7).cos());
        let mut xa = xa0.clone();
        let mut y_sim = DVector::zeros(20 * q);
        for k in 0..20 {
            let mv = if k < 3 {
                du.rows(k * 3, 3).into_owned()
            } else {
                DVector::zeros(3)
            };
            xa = &aa * &xa + &ba * mv;
            y_sim.rows_mut(k * q, q).copy_from(&xa.rows(nx, q));
        }
        let y_pred = m.p() * &xa0 + m.h() * &du;
        assert!(
            (&y_sim - &y_pred).amax() < 1e-13,
            "{}",
            (&y_sim - &y_pred).amax()
        );

        // And the augmented model is the original plant in Δ form: run the
        // plant with u = Σ Δu and compare outputs.
        let mut x = DVector::from_fn(nx, |i, _| 0.05 * i as f64);
        let x_prev = &x - DVector::from_fn(nx, |i, _| 0.01 * (i as f64).cos());
        let mut u = DVector::from_vec(vec![0.1, -0.2, 0.3]);
        // x(k) = A x(k−1) + B u(k−1) must hold for a consistent Δx.
        x = &ad * &x_prev + &bd * &u;
        let xa0 = {
            let mut v = DVector::zeros(na);
            v.rows_mut(0, nx).copy_from(&(&x - &x_prev));
            v.rows_mut(nx, q).copy_from(&(&c * &x));
            v
        };
        let y_pred = m.p() * &xa0 + m.h() * &du;
        for k in 0..20 {
            if k < 3 {
                u += du.rows(k * 3, 3);
            }
            x = &ad * &x + &bd * &u;
            let y = &c * &x;
            assert!((y - y_pred.rows(k * q, q)).amax() < 1e-12);
        }
    }

    fn loose(nu: usize) -> MoveBounds {
        let big = [1e6; 3];
        let small = [-1e6; 3];
        MoveBounds::uniform(nu, &small, &big, &small, &big)
    }

    #[test]
    fn unconstrained_solution_is_the_closed_form() {
        let mut m = mpc([1.5, -9.81, -0.625], 0.02);
        let xa: Vec<f64> = (0..9).map(|i| 0.2 * (i as f64 - 4.0)).collect();
        let rs: Vec<f64> = (0..60).map(|i| 0.01 * (i as f64).sin()).collect();
        let step = m.solve(&xa, Some(&rs), &[0.0; 3], &loose(3));
        assert_eq!(step.status, QpStatus::Solved);
        assert!(!step.fallback);
        // ΔU* = (HᵀQ̄H + W̄)⁻¹ HᵀQ̄ (Rs − P x_a).
        let qbar = DMatrix::from_diagonal(&DVector::from_fn(60, |k, _| [1.0, 2.0, 0.5][k % 3]));
        let wbar = DMatrix::from_diagonal(&DVector::from_fn(9, |k, _| [0.1, 0.2, 0.05][k % 3]));
        let h = m.h().clone();
        let lhs = h.transpose() * &qbar * &h + wbar;
        let rhs = h.transpose() * &qbar * (DVector::from_vec(rs) - m.p() * DVector::from_vec(xa));
        let closed = lhs.lu().solve(&rhs).unwrap();
        assert!((&step.du_all - &closed).amax() < 1e-10 * closed.amax().max(1.0));
    }

    #[test]
    fn constrained_solution_satisfies_kkt() {
        let mut m = mpc([1.5, -9.81, -0.625], 0.02);
        let xa: Vec<f64> = (0..9).map(|i| 0.5 * (i as f64 - 4.0)).collect();
        let bounds = MoveBounds::uniform(
            3,
            &[-0.1, -0.1, -2.0],
            &[0.1, 0.1, 2.0],
            &[-0.04, -0.04, -0.5],
            &[0.04, 0.04, 0.5],
        );
        let u_prev = [0.05, -0.08, 0.3];
        let step = m.solve(&xa, None, &u_prev, &bounds);
        assert_eq!(step.status, QpStatus::Solved);
        assert!(step.iterations > 0, "the test should bind constraints");
        let (f, b, x) = m.last_problem();
        let (f, b, x) = (f.to_vec(), b.to_vec(), x.to_vec());
        let lam = m.multipliers().to_vec();
        let n = 9;
        let hm = m.hessian();
        let a = m.constraint_matrix();
        let mut worst: f64 = 0.0;
        for j in 0..n {
            let mx: f64 = (0..n).map(|k| hm[j * n + k] * x[k]).sum();
            let atl: f64 = (0..36).map(|i| a[i * n + j] * lam[i]).sum();
            worst = worst.max((mx + f[j] + atl).abs());
        }
        for i in 0..36 {
            let ax: f64 = (0..n).map(|k| a[i * n + k] * x[k]).sum();
            worst = worst.max((ax - b[i]).max(0.0));
            worst = worst.max((-lam[i]).max(0.0));
            worst = worst.max((lam[i] * (b[i] - ax)).abs());
        }
        assert!(worst < 1e-8, "KKT residual {worst}");
        assert!(lam.iter().filter(|l| **l > 0.0).count() >= 1);
        // Same answer as Clarabel on the identical data.
        let xc = super::super::qp::solve_clarabel(hm, &f, a, &b).unwrap();
        for (p, q) in x.iter().zip(&xc) {
            assert!((p - q).abs() < 1e-6);
        }
        // The applied input respects every bound.
        for r in 0..3 {
            let u = u_prev[r] + step.du[r];
            assert!(u <= bounds.u_max[(0, r)] + 1e-12 && u >= bounds.u_min[(0, r)] - 1e-12);
            assert!(step.du[r].abs() <= bounds.du_max[(0, r)] + 1e-12);
        }
    }

    #[test]
    fn infeasible_bounds_fall_back_to_the_saturated_unconstrained_move() {
        let mut m = mpc([1.5, -9.81, -0.625], 0.02);
        let xa = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.5];
        // The input in force is 1.0 above its bound but may move only 0.1 per
        // step: no ΔU satisfies the bounds within the control horizon.
        let bounds = MoveBounds::uniform(3, &[-0.5; 3], &[0.5; 3], &[-0.1; 3], &[0.1; 3]);
        let u_prev = [1.5, 0.0, 0.0];
        let step = m.solve(&xa, None, &u_prev, &bounds);
        assert!(step.fallback);
        assert_eq!(step.status, QpStatus::Infeasible);
        // The input goes back inside its bound (u wins over Δu) ...
        assert!((u_prev[0] + step.du[0] - 0.5).abs() < 1e-12);
        // ... and the other axes take the clipped unconstrained move.
        let mut unc = [0.0; 3];
        m.unconstrained_move(&xa, None, &mut unc);
        for r in 1..3 {
            assert!((step.du[r] - unc[r].clamp(-0.1, 0.1)).abs() < 1e-12);
        }
        // Bounds that cross (lo > hi) are infeasible too, not a panic.
        let bad = MoveBounds::uniform(3, &[1.0; 3], &[-1.0; 3], &[-0.1; 3], &[0.1; 3]);
        let step = m.solve(&xa, None, &[0.0; 3], &bad);
        assert!(step.fallback && step.du.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn output_horizons_are_checked_and_zero_the_weights_beyond() {
        let m = mpc([1.5, -9.81, -0.625], 0.02);
        assert!(matches!(
            m.clone().with_output_horizons(&[20, 0, 20]),
            Err(MpcError::OutputHorizon { horizon: 0, ny: 20 })
        ));
        assert!(matches!(
            m.clone().with_output_horizons(&[20, 21, 20]),
            Err(MpcError::OutputHorizon { horizon: 21, .. })
        ));
        assert!(matches!(
            m.clone().with_output_horizons(&[20, 20]),
            Err(MpcError::Dimensions(_))
        ));
        // Axis 1 weighted over 10 steps of 20 is the 10-step MPC's axis 1.
        let mut part = m.with_output_horizons(&[20, 10, 20]).unwrap();
        let (a, b, c) = double_integrators([1.5, -9.81, -0.625]);
        let mut ten =
            AugmentedMpc::new(a, &b, c, 0.02, 10, 3, &[1.0, 2.0, 0.5], &[0.1, 0.2, 0.05]).unwrap();
        let xa: Vec<f64> = (0..9).map(|i| 0.2 * (i as f64 - 4.0)).collect();
        let (mut d1, mut d2) = ([0.0; 3], [0.0; 3]);
        part.unconstrained_move(&xa, None, &mut d1);
        ten.unconstrained_move(&xa, None, &mut d2);
        assert!((d1[1] - d2[1]).abs() < 1e-9 * d2[1].abs());
        assert!((d1[0] - d2[0]).abs() > 1e-6, "axis 0 keeps its 20 steps");
    }

    #[test]
    fn bad_models_are_refused() {
        let (a, b, c) = double_integrators([1.0; 3]);
        assert!(matches!(
            AugmentedMpc::new(a.clone(), &b, c.clone(), 0.02, 3, 5, &[1.0; 3], &[1.0; 3]),
            Err(MpcError::Horizon { .. })
        ));
        assert!(matches!(
            AugmentedMpc::new(a.clone(), &b, c.clone(), -1.0, 20, 3, &[1.0; 3], &[1.0; 3]),
            Err(MpcError::SampleTime(_))
        ));
        assert!(matches!(
            AugmentedMpc::new(a.clone(), &b, c.clone(), 0.02, 20, 3, &[1.0; 3], &[0.0; 3]),
            Err(MpcError::Weights(_))
        ));
        assert!(matches!(
            AugmentedMpc::new(a, &b, c, 0.02, 20, 3, &[1.0; 2], &[1.0; 3]),
            Err(MpcError::Dimensions(_))
        ));
    }
}

#[cfg(test)]
mod closed_loop_tests {
    use super::*;

    /// The velocity-form MPC on its own (discrete) model with a constant
    /// unknown input disturbance: the embedded integrator drives the output
    /// error to zero.
    #[test]
    fn linear_closed_loop_rejects_a_constant_disturbance() {
        let mut a = DMatrix::zeros(6, 6);
        let mut b = DMatrix::zeros(6, 3);
        let mut c = DMatrix::zeros(3, 6);
        let k = [9.81, -9.81, -0.625];
        for i in 0..3 {
            a[(i, 3 + i)] = 1.0;
            b[(3 + i, i)] = k[i];
            c[(i, i)] = 1.0;
        }
        let dt = 0.02;
        let mut m = AugmentedMpc::new(a, &b, c, dt, 20, 3, &[1.0; 3], &[0.01, 0.01, 1e-4]).unwrap();
        let (ad, bd) = (m.a_d().clone(), m.b_d().clone());
        let d = DVector::from_vec(vec![0.02, -0.01, 0.3]);
        let mut x = DVector::from_vec(vec![0.1, -0.2, 0.05, 0.0, 0.0, 0.0]);
        let mut x_prev = x.clone();
        let mut u = DVector::zeros(3);
        let bounds = MoveBounds::uniform(3, &[-1e6; 3], &[1e6; 3], &[-1e6; 3], &[1e6; 3]);
        for _ in 0..400 {
            let mut xa = vec![0.0; 9];
            for i in 0..6 {
                xa[i] = x[i] - x_prev[i];
            }
            for i in 0..3 {
                xa[6 + i] = x[i];
            }
            let step = m.solve(&xa, None, u.as_slice(), &bounds);
            assert!(!step.fallback);
            u += &step.du;
            x_prev = x.clone();
            x = &ad * &x + &bd * (&u + &d);
        }
        for i in 0..3 {
            assert!(x[i].abs() < 1e-6, "axis {i}: {}", x[i]);
        }
    }
}
