//! Equality rows: start state, waypoints, continuity of derivatives 0..4,
//! rest at holds and at the end.

use super::Row;
use crate::planner::bernstein::{endpoint_derivative, falling};
use crate::planner::problem::Setup;

/// Waypoints, start state, continuity of derivatives 0..4, rest at holds and
/// at the end. Derivative rows are written on differenced control points
/// (divided by n!/(n−k)!/T^k) to keep their coefficients near 1.
pub(crate) fn equalities(setup: &Setup, durations: &[f64]) -> Vec<Row> {
    equalities_with_orders(setup, durations)
        .into_iter()
        .map(|(r, _)| r)
        .collect()
}

/// [`equalities`], each with the order k of the derivative it equates: a
/// row is m·Σ_seg T_seg^(−k)·(Δᵏc)_seg = m·(the physical value), with m
/// fixed, which is how the time allocation differentiates it in T.
pub(crate) fn equalities_with_orders(setup: &Setup, durations: &[f64]) -> Vec<(Row, usize)> {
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
        if is_arm && s.arm_rate == 0.0 {
            // An arm at rest starts smoothly: no arm acceleration, jerk or
            // snap at the start. A moving arm (a re-plan in flight) keeps
            // only its length and rate: its acceleration is not measured,
            // and pinned to zero it would force the first control points
            // onto a line that, stretched over a long leg, leaves the arm's
            // range (no timing then keeps it).
            starts.extend(std::iter::repeat_n(0.0, rest - 1));
        }
        for (k, &v) in starts.iter().enumerate() {
            let mul = durations[0].powi(k as i32) / falling(n, k);
            rows.push((
                Row {
                    entries: deriv(0, dim, k, false, mul),
                    rhs: v * mul,
                },
                k,
            ));
        }
        for i in 0..nl {
            let last = i + 1 == nl;
            if is_arm {
                if let Some(l) = legs[i].arm_at_end {
                    rows.push((
                        Row {
                            entries: vec![(setup.var(i, 3, n), 1.0)],
                            rhs: l,
                        },
                        0,
                    ));
                }
            } else {
                rows.push((
                    Row {
                        entries: vec![(setup.var(i, dim, n), 1.0)],
                        rhs: legs[i].to[dim],
                    },
                    0,
                ));
            }
            if last {
                // End in hover: position derivatives 1..4 (arm rate and
                // acceleration) vanish.
                let orders = if is_arm { 2 } else { rest };
                for k in 1..=orders {
                    let mul = durations[i].powi(k as i32) / falling(n, k);
                    rows.push((
                        Row {
                            entries: deriv(i, dim, k, true, mul),
                            rhs: 0.0,
                        },
                        k,
                    ));
                }
                continue;
            }
            // Junction i | i+1.
            if is_arm {
                rows.push((
                    Row {
                        entries: vec![(setup.var(i, 3, n), 1.0), (setup.var(i + 1, 3, 0), -1.0)],
                        rhs: 0.0,
                    },
                    0,
                ));
            } else {
                rows.push((
                    Row {
                        entries: vec![(setup.var(i + 1, dim, 0), 1.0)],
                        rhs: legs[i].to[dim],
                    },
                    0,
                ));
            }
            if legs[i].hold > 0.0 {
                // At rest through the hold: derivatives vanish on both sides.
                for k in 1..=rest {
                    for (seg, at_end) in [(i, true), (i + 1, false)] {
                        let mul = durations[seg].powi(k as i32) / falling(n, k);
                        rows.push((
                            Row {
                                entries: deriv(seg, dim, k, at_end, mul),
                                rhs: 0.0,
                            },
                            k,
                        ));
                    }
                }
            } else {
                for k in 1..=4.min(n) {
                    let tr = durations[i].min(durations[i + 1]);
                    let mul = tr.powi(k as i32) / falling(n, k);
                    let mut e = deriv(i, dim, k, true, mul);
                    e.extend(deriv(i + 1, dim, k, false, -mul));
                    rows.push((
                        Row {
                            entries: e,
                            rhs: 0.0,
                        },
                        k,
                    ));
                }
            }
        }
    }
    rows
}
