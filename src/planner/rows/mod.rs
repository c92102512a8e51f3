//! The QP's constraint rows, one file per kind:
//! - [`equality`]: start state, waypoints, continuity, rest;
//! - [`arm`]: arm range and rate on the arm's control points;
//! - [`corridor`]: |e_a·d| + l ≤ δ on control points (or the paper's samples);
//! - [`grid`]: rows added where the verification grid finds a breach
//!   (per-axis velocity and acceleration, cruise speed, sampled corridors).
//!
//! Bounds on control points hold for every t (convex hull). A new bound
//! is a new file here returning its [`Ineq`]s, called from [`candidates`].

pub(crate) mod arm;
pub(crate) mod corridor;
pub(crate) mod equality;
pub(crate) mod grid;

use super::error::Limit;
use super::problem::Setup;

pub(crate) use equality::{equalities, equalities_with_orders};
pub(crate) use grid::{grid_refinement, grid_row, grid_steps, GridRow};

/// Rows are tightened by this much (m, on arm and corridor rows) so that the
/// solver's own tolerance cannot put the curve past a bound.
pub(crate) const LENGTH_MARGIN: f64 = 1e-7;
/// Relative tightening of rate bounds, for the same reason.
pub(crate) const RATE_MARGIN: f64 = 1e-6;
/// Relative tightening of the velocity and acceleration rows, which hold
/// at grid instants only: between two rows on a plateau at the bound the
/// curve bulges by about h²/8 of its second derivative (≈ 1e-4 of the
/// bound at the 5 ms trial grid), which the verification, on its own grid,
/// would otherwise find as a breach of every plateau.
pub(crate) const GRID_ROW_MARGIN: f64 = 1e-3;

/// A sparse linear row aᵀx (≤ or =) rhs.
#[derive(Debug, Clone)]
pub(crate) struct Row {
    pub entries: Vec<(usize, f64)>,
    pub rhs: f64,
}

impl Row {
    pub fn value(&self, x: &[f64]) -> f64 {
        self.entries.iter().map(|&(j, a)| a * x[j]).sum()
    }
}

/// A candidate inequality: `row` goes to the solver (tightened), `bound` is
/// what the check compares against.
#[derive(Debug, Clone)]
pub(crate) struct Ineq {
    pub row: Row,
    pub bound: f64,
    pub leg: usize,
    pub limit: Limit,
}

/// Every bound row, per leg: arm range and rate, and the corridor rows of
/// the chosen mode (velocity and acceleration come from [`grid`]).
pub(crate) fn candidates(setup: &Setup, durations: &[f64]) -> Vec<Ineq> {
    let mut out = Vec::new();
    for (i, &t) in durations.iter().enumerate() {
        out.extend(arm::rows(setup, i, t));
        out.extend(corridor::rows(setup, i));
    }
    if arm::is_constant(setup) {
        // The arm's solution is known and inside its bounds (see `qp::solve`):
        // its rows would only add rounds for solver-tolerance noise.
        out.retain(|c| !matches!(c.limit, Limit::ArmRange | Limit::ArmRate));
    }
    out
}
