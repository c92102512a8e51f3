//! Polynomial pieces: a Bernstein segment in the power basis with its
//! time-derivative tables, for dense evaluation (verification grid, grid rows).

use super::bernstein::to_power;

/// Channels of [`PolySeg::grid_values`], in this order: velocity,
/// acceleration, jerk and snap (x, y, z each), arm length and rate, then
/// position (x, y, z) and one zero so that pairs of channels line up.
pub(crate) const GRID_STRIDE: usize = 18;
/// The channels every grid point needs: everything but the position.
pub(crate) const GRID_NO_POS: usize = 14;
pub(crate) const GRID_POS: usize = 14;

/// A segment in the power basis of s, with derivative tables up to
/// `max_order` already scaled to time derivatives: fast to evaluate on a
/// dense grid (Horner) without allocating.
pub(crate) struct PolySeg {
    pub t0: f64,
    pub duration: f64,
    np1: usize,
    orders: usize,
    /// coef[((dim · (orders+1)) + order) · np1 + j]
    coef: Vec<f64>,
    /// The verification grid's channels (see `GRID_STRIDE`), transposed:
    /// grid[j · GRID_STRIDE + channel], for a table with `max_order` ≥ 4.
    grid: Vec<f64>,
}

impl PolySeg {
    pub fn new(t0: f64, duration: f64, control: &[Vec<f64>; 4], max_order: usize) -> Self {
        let np1 = control[0].len();
        let orders = max_order + 1;
        let mut coef = vec![0.0; 4 * orders * np1];
        for (dim, c) in control.iter().enumerate() {
            let mut a = to_power(c);
            for k in 0..orders {
                let scale = duration.powi(-(k as i32));
                for (j, v) in a.iter().enumerate() {
                    coef[(dim * orders + k) * np1 + j] = v * scale;
                }
                // d/ds of Σ a_j s^j.
                a = (1..a.len()).map(|j| a[j] * j as f64).collect();
                if a.is_empty() {
                    break;
                }
            }
        }
        let mut grid = Vec::new();
        if orders >= 5 {
            let channels: [(usize, usize); GRID_STRIDE - 1] = [
                (0, 1),
                (1, 1),
                (2, 1),
                (0, 2),
                (1, 2),
                (2, 2),
                (0, 3),
                (1, 3),
                (2, 3),
                (0, 4),
                (1, 4),
                (2, 4),
                (3, 0),
                (3, 1),
                (0, 0),
                (1, 0),
                (2, 0),
            ];
            grid = vec![0.0; GRID_STRIDE * np1];
            for (ch, &(dim, order)) in channels.iter().enumerate() {
                for j in 0..np1 {
                    grid[j * GRID_STRIDE + ch] = coef[(dim * orders + order) * np1 + j];
                }
            }
        }
        Self {
            t0,
            duration,
            np1,
            orders,
            coef,
            grid,
        }
    }

    /// The first `K` grid channels at s (`K` = `GRID_NO_POS` or
    /// `GRID_STRIDE`): one Horner pass over a fixed-size array, so the
    /// multiply-add chains run side by side (vectorized).
    pub fn grid_values<const K: usize>(&self, s: f64) -> [f64; K] {
        debug_assert!(K <= GRID_STRIDE && !self.grid.is_empty());
        let mut out = [0.0; K];
        for c in self.grid.chunks_exact(GRID_STRIDE).rev() {
            for (o, &cj) in out.iter_mut().zip(&c[..K]) {
                *o = *o * s + cj;
            }
        }
        out
    }

    /// Time derivative `order` of `dim` at normalized time s.
    pub fn value(&self, dim: usize, order: usize, s: f64) -> f64 {
        if order >= self.orders {
            return 0.0;
        }
        let c = &self.coef[(dim * self.orders + order) * self.np1..][..self.np1];
        c.iter().rev().fold(0.0, |acc, &v| acc * s + v)
    }
}
