//! The exact QP handed to the solver, as JSON (INTERFACES.md §1,
//! `--export-qp` / `--export-mpc-qp`), so any other solver can be run on the
//! identical problem: min ½xᵀPx + qᵀx, Ax + s = b, s in (zero^n_eq × nonneg^n_ineq).

use serde::{Deserialize, Serialize};

/// A compressed-sparse-column matrix (P: upper triangle only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Csc {
    pub colptr: Vec<usize>,
    pub rowval: Vec<usize>,
    pub nzval: Vec<f64>,
}

/// Cone sizes: `zero` equality rows first, then `nonneg` inequality rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Cones {
    pub zero: usize,
    pub nonneg: usize,
}

/// The whole problem and the solution found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QpJson {
    /// Variables.
    pub n: usize,
    /// Constraint rows.
    pub m: usize,
    #[serde(rename = "P")]
    pub p: Csc,
    pub q: Vec<f64>,
    #[serde(rename = "A")]
    pub a: Csc,
    pub b: Vec<f64>,
    pub cones: Cones,
    /// The solution found.
    pub x: Vec<f64>,
    pub solve_time_s: f64,
}

impl Csc {
    /// From a Clarabel matrix.
    pub fn from_clarabel(m: &clarabel::algebra::CscMatrix<f64>) -> Self {
        Self {
            colptr: m.colptr.clone(),
            rowval: m.rowval.clone(),
            nzval: m.nzval.clone(),
        }
    }

    /// From a dense column-major matrix with `rows` rows; `upper` keeps the
    /// upper triangle only (for P).
    pub fn from_dense(
        rows: usize,
        cols: usize,
        at: impl Fn(usize, usize) -> f64,
        upper: bool,
    ) -> Self {
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        for j in 0..cols {
            let last = if upper { (j + 1).min(rows) } else { rows };
            for i in 0..last {
                let v = at(i, j);
                if v != 0.0 {
                    rowval.push(i);
                    nzval.push(v);
                }
            }
            colptr.push(rowval.len());
        }
        Self {
            colptr,
            rowval,
            nzval,
        }
    }

    /// y += M·x (M stored fully) or, with `symmetric_upper`, the symmetric
    /// matrix whose upper triangle is stored. Lets tests check a saved problem.
    pub fn mul_add(&self, x: &[f64], y: &mut [f64], symmetric_upper: bool) {
        for j in 0..self.colptr.len().saturating_sub(1) {
            for k in self.colptr[j]..self.colptr[j + 1] {
                let i = self.rowval[k];
                let v = self.nzval[k];
                y[i] += v * x[j];
                if symmetric_upper && i != j {
                    y[j] += v * x[i];
                }
            }
        }
    }
}

impl QpJson {
    /// Write pretty JSON to `path`.
    pub fn write(&self, path: &std::path::Path) -> std::io::Result<()> {
        let text = serde_json::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }

    /// Largest violation of the constraints by `x`: equality residual
    /// |Ax − b| on the zero rows and max(0, Ax − b) on the inequality rows.
    pub fn max_violation(&self, x: &[f64]) -> f64 {
        let mut ax = vec![0.0; self.m];
        self.a.mul_add(x, &mut ax, false);
        ax.iter()
            .zip(&self.b)
            .enumerate()
            .map(|(i, (lhs, rhs))| {
                let r = lhs - rhs;
                if i < self.cones.zero {
                    r.abs()
                } else {
                    r.max(0.0)
                }
            })
            .fold(0.0, f64::max)
    }

    /// Objective ½xᵀPx + qᵀx.
    pub fn objective(&self, x: &[f64]) -> f64 {
        let mut px = vec![0.0; self.n];
        self.p.mul_add(x, &mut px, true);
        0.5 * px.iter().zip(x).map(|(a, b)| a * b).sum::<f64>()
            + self.q.iter().zip(x).map(|(a, b)| a * b).sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_upper_triangle_round_trips_through_mul() {
        let m = [[2.0, 1.0], [1.0, 3.0]];
        let c = Csc::from_dense(2, 2, |i, j| m[i][j], true);
        assert_eq!(c.nzval, vec![2.0, 1.0, 3.0]);
        let mut y = vec![0.0; 2];
        c.mul_add(&[1.0, 2.0], &mut y, true);
        assert_eq!(y, vec![4.0, 7.0]);
    }
}
