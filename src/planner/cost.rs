//! The cost μr Σ∫‖r⁽⁴⁾‖² + μl Σ∫ l̈² as the QP's P matrix.

use super::bernstein::derivative_energy;
use super::problem::Setup;
use clarabel::algebra::CscMatrix;

/// The exact cost μr Σ∫‖r⁽⁴⁾‖² + μl Σ∫ l̈², upper triangle, block diagonal
/// per segment and dimension, scaled so its largest entry is about 1 (the
/// optimum does not change).
pub(crate) fn hessian(setup: &Setup, durations: &[f64]) -> CscMatrix<f64> {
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
