//! The planned trajectory σ(t) = [x, y, z, l]: a piecewise polynomial in the
//! Bernstein basis on each segment's normalized time s = (t − t0)/T ∈ [0, 1].
//!
//! The Bernstein control points are what the planner's QP solves for; they
//! also bound the curve (convex hull), which is how corridor and arm limits
//! hold between samples.

use morphlink_vehicle::FlatOutput;
use nalgebra::{Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Number of planned dimensions: x, y, z (NED, m) and the arm length l (m).
pub const DIMS: usize = 4;

/// Control points per dimension evaluated without allocating (degree ≤ 15,
/// the planner's range).
const STACK_POINTS: usize = 16;

/// One polynomial piece.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Start time, s, in the plan's time base.
    pub t0: f64,
    /// Duration T > 0, s.
    pub duration: f64,
    /// Bernstein control points per dimension (x, y, z, l), degree + 1 each.
    pub control: [Vec<f64>; DIMS],
}

/// A whole plan: consecutive segments, one per leg, and a constant yaw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub segments: Vec<Segment>,
    /// Heading held along the plan, rad (the seed flies ψ = 0).
    pub yaw: f64,
}

impl Segment {
    pub fn degree(&self) -> usize {
        self.control[0].len().saturating_sub(1)
    }

    pub fn t1(&self) -> f64 {
        self.t0 + self.duration
    }

    /// The `order`-th time derivative of dimension `dim` at normalized time `s`.
    pub fn eval_dim(&self, dim: usize, s: f64, order: usize) -> f64 {
        let n = self.degree();
        if order > n {
            return 0.0;
        }
        // Differencing the control points `order` times gives the derivative's
        // control points (times n!/(n−order)! / T^order). Worked on a stack
        // copy (the planner's degrees fit); only a longer, deserialized
        // segment allocates.
        let src = &self.control[dim];
        let mut stack = [0.0; STACK_POINTS];
        let mut heap = Vec::new();
        let c: &mut [f64] = if src.len() <= STACK_POINTS {
            stack[..src.len()].copy_from_slice(src);
            &mut stack[..src.len()]
        } else {
            heap.extend_from_slice(src);
            &mut heap
        };
        for k in 0..order {
            for i in 0..(n - k) {
                c[i] = c[i + 1] - c[i];
            }
        }
        let m = n - order;
        let scale: f64 =
            (0..order).map(|k| (n - k) as f64).product::<f64>() / self.duration.powi(order as i32);
        scale * de_casteljau(&mut c[..=m], s)
    }

    /// All four dimensions' `order`-th derivative at absolute time `t`
    /// (clamped into the segment).
    pub fn eval(&self, t: f64, order: usize) -> Vector4<f64> {
        let s = ((t - self.t0) / self.duration).clamp(0.0, 1.0);
        Vector4::from_fn(|d, _| self.eval_dim(d, s, order))
    }
}

/// Evaluate a Bernstein polynomial with control points `c` at `s` (in place).
fn de_casteljau(c: &mut [f64], s: f64) -> f64 {
    let n = c.len();
    if n == 0 {
        return 0.0;
    }
    for k in 1..n {
        for i in 0..(n - k) {
            c[i] = (1.0 - s) * c[i] + s * c[i + 1];
        }
    }
    c[0]
}

impl Trajectory {
    /// Plan start time (the first segment's t0), s.
    pub fn start_time(&self) -> f64 {
        self.segments.first().map_or(0.0, |s| s.t0)
    }

    /// Plan end time, s.
    pub fn end_time(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.t1())
    }

    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        self.end_time() - self.start_time()
    }

    /// Index of the segment that holds time `t` (the first one before the
    /// start, the last one after the end).
    pub fn segment_index(&self, t: f64) -> usize {
        match self
            .segments
            .binary_search_by(|s| s.t0.partial_cmp(&t).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i,
            Err(0) => 0,
            Err(i) => i - 1,
        }
        .min(self.segments.len().saturating_sub(1))
    }

    /// The `order`-th derivative of [x, y, z, l] at `t`. Outside the plan the
    /// vehicle holds the end point: derivatives vanish there.
    pub fn eval(&self, t: f64, order: usize) -> Vector4<f64> {
        if self.segments.is_empty() {
            return Vector4::zeros();
        }
        let outside = t < self.start_time() || t > self.end_time();
        if outside && order > 0 {
            return Vector4::zeros();
        }
        self.segments[self.segment_index(t)].eval(t, order)
    }

    /// Position (NED) at `t`.
    pub fn position(&self, t: f64) -> Vector3<f64> {
        self.eval(t, 0).fixed_rows::<3>(0).into()
    }

    /// Arm length at `t`.
    pub fn arm(&self, t: f64) -> f64 {
        self.eval(t, 0)[3]
    }

    /// The flat output at `t`: position to snap, yaw, arm to l̈ — what the
    /// flatness map and the MPC's reference need.
    pub fn flat_output(&self, t: f64) -> FlatOutput {
        let d: [Vector4<f64>; 5] = std::array::from_fn(|k| self.eval(t, k));
        FlatOutput {
            pos: std::array::from_fn(|k| d[k].fixed_rows::<3>(0).into()),
            yaw: [self.yaw, 0.0, 0.0],
            arm: [d[0][3], d[1][3], d[2][3]],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bernstein control points of the monomial t^k on [0, 1] are
    /// C(i, k)/C(n, k); use that to check evaluation and derivatives.
    fn binom(n: usize, k: usize) -> f64 {
        if k > n {
            return 0.0;
        }
        (0..k).fold(1.0, |acc, j| acc * (n - j) as f64 / (j + 1) as f64)
    }

    #[test]
    fn derivatives_of_a_monomial_are_exact() {
        // 7: on the stack; 20: more points than the stack buffer holds.
        for n in [7, 20] {
            let k = 3;
            let ctrl: Vec<f64> = (0..=n).map(|i| binom(i, k) / binom(n, k)).collect();
            let seg = Segment {
                t0: 1.0,
                duration: 2.0,
                control: [ctrl.clone(), ctrl.clone(), ctrl.clone(), ctrl],
            };
            // Segment value is s^3 with s = (t−1)/2.
            let t = 1.8;
            let s: f64 = 0.4;
            assert!((seg.eval(t, 0)[0] - s.powi(3)).abs() < 1e-14);
            assert!((seg.eval(t, 1)[1] - 3.0 * s * s / 2.0).abs() < 1e-14);
            assert!((seg.eval(t, 2)[2] - 6.0 * s / 4.0).abs() < 1e-14);
            assert!((seg.eval(t, 3)[3] - 6.0 / 8.0).abs() < 1e-13);
            assert!(seg.eval(t, 4)[0].abs() < 1e-11);
        }
    }

    #[test]
    fn trajectory_picks_segments_and_holds_outside() {
        let seg = |t0: f64, a: f64, b: f64| Segment {
            t0,
            duration: 1.0,
            control: [vec![a, b], vec![0.0, 0.0], vec![0.0, 0.0], vec![0.18, 0.18]],
        };
        let tr = Trajectory {
            segments: vec![seg(0.0, 0.0, 1.0), seg(1.0, 1.0, 3.0)],
            yaw: 0.0,
        };
        assert_eq!(tr.segment_index(0.5), 0);
        assert_eq!(tr.segment_index(1.5), 1);
        assert!((tr.position(1.5).x - 2.0).abs() < 1e-15);
        assert!((tr.position(5.0).x - 3.0).abs() < 1e-15);
        assert_eq!(tr.eval(5.0, 1), Vector4::zeros());
        assert!((tr.eval(0.5, 1)[0] - 1.0).abs() < 1e-15);
        assert!((tr.flat_output(1.2).arm[0] - 0.18).abs() < 1e-15);
    }
}
