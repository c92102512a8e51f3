//! Corridor rows ±e_a·d(t) + l(t) ≤ δ, on control points (every t) or at
//! the paper's h samples.

use super::{Ineq, Row, LENGTH_MARGIN};
use crate::planner::bernstein::basis;
use crate::planner::error::Limit;
use crate::planner::problem::Setup;

/// The corridor rows of leg `i` (none without a corridor): on every control
/// point of the offset and arm, or at the paper's h samples.
pub(crate) fn rows(setup: &Setup, i: usize) -> Vec<Ineq> {
    let n = setup.degree;
    let mut out = Vec::new();
    if let Some(c) = &setup.legs[i].corridor {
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
    out
}

/// Corridor rows ±e_a·d(s) + l(s) ≤ δ for each world axis a, where the
/// curve's value is Σ_k w_k c_k (w: a control point's indicator, or the
/// Bernstein basis at a sample).
pub(crate) fn corridor_rows(setup: &Setup, leg: usize, w: &[f64], delta: f64) -> Vec<Ineq> {
    (0..3)
        .flat_map(|a| [1.0, -1.0].map(|sign| (a, sign)))
        .filter_map(|(a, sign)| corridor_row(setup, leg, w, delta, a, sign))
        .collect()
}

/// One corridor row; `None` on an axis the leg runs along (no offset there:
/// l ≤ δ follows from the other axes' rows, and a duplicate pair would
/// degenerate the KKT system).
pub(crate) fn corridor_row(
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
