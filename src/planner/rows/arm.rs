//! Arm rows: length within [l_min, l_max] and |l̇| ≤ rate_max on the arm's
//! control points (and their first differences), so for every t.

use super::{Ineq, Row, LENGTH_MARGIN, RATE_MARGIN};
use crate::planner::bernstein::basis;
use crate::planner::error::Limit;
use crate::planner::problem::Setup;

/// The arm rows of leg `i`, flown in `t` seconds.
pub(crate) fn rows(setup: &Setup, i: usize, t: f64) -> Vec<Ineq> {
    let n = setup.degree;
    let v = setup.vehicle;
    let leg = &setup.legs[i];
    let mut out = Vec::new();
    let push =
        |out: &mut Vec<Ineq>, leg, limit, entries: Vec<(usize, f64)>, bound: f64, tight: f64| {
            out.push(Ineq {
                row: Row {
                    entries,
                    rhs: bound - tight,
                },
                bound,
                leg,
                limit,
            })
        };
    // Control points that equalities pin (start length and rate, a
    // required length at either end) may sit on a bound: no tightening.
    let rest = setup.rest_orders();
    let last = i + 1 == setup.legs.len();
    let end_run = if leg.hold > 0.0 {
        rest
    } else if last {
        2
    } else {
        0
    };
    let prev = i.checked_sub(1).map(|p| &setup.legs[p]);
    let pinned = |k: usize| {
        (i == 0 && k <= rest)
            || (leg.arm_at_end.is_some() && k >= n - end_run)
            || prev
                .is_some_and(|p| p.arm_at_end.is_some() && k <= if p.hold > 0.0 { rest } else { 0 })
    };
    // The range on control points: the leg's own, or, for a first leg
    // from a moving arm that the pinned start rate would carry out of the
    // range over the leg, those of its two parts split at `s`.
    let hulls = match start_split(setup, i, t) {
        Some(s) => split_points(n, s),
        None => (0..=n).map(|k| vec![(k, 1.0)]).collect(),
    };
    for w in hulls {
        let entries: Vec<(usize, f64)> = w.iter().map(|&(k, a)| (setup.var(i, 3, k), a)).collect();
        let neg = entries.iter().map(|&(c, a)| (c, -a)).collect();
        let m = if w.iter().all(|&(k, _)| pinned(k)) {
            0.0
        } else {
            LENGTH_MARGIN
        };
        push(&mut out, i, Limit::ArmRange, entries, v.arm.max, m);
        push(&mut out, i, Limit::ArmRange, neg, -v.arm.min, m);
    }
    // First differences of control points bound the first derivative:
    // l̇ control points are n/T·(c_{k+1} − c_k).
    let first =
        |k: usize, sign: f64| vec![(setup.var(i, 3, k + 1), sign), (setup.var(i, 3, k), -sign)];
    let rate = v.arm.rate_max * t / n as f64;
    for k in 0..n {
        for sign in [1.0, -1.0] {
            let m = if pinned(k) || pinned(k + 1) {
                0.0
            } else {
                rate * RATE_MARGIN
            };
            push(&mut out, i, Limit::ArmRate, first(k, sign), rate, m);
        }
    }
    out
}

/// Where to split the first leg's arm curve for its range rows, if at all:
/// the second control point is the start length plus rate·T/n, pinned by
/// the start rate, so over a long leg a re-plan from an arm still moving
/// toward a bound (the corridor's exit, 3 mm above the minimum) has its
/// hull, not its curve, out of the range, and no timing would do (growing
/// the leg only moves that point further). On the left part, split at s,
/// that point moves only s·rate·T/n; s keeps it within half the gap.
fn start_split(setup: &Setup, i: usize, t: f64) -> Option<f64> {
    let (l, rate) = (setup.start.arm, setup.start.arm_rate);
    if i != 0 || rate == 0.0 {
        return None;
    }
    let arm = &setup.vehicle.arm;
    let gap = if rate < 0.0 { l - arm.min } else { arm.max - l };
    let drift = rate.abs() * t / setup.degree as f64;
    (drift > 0.5 * gap).then(|| (0.5 * gap / drift).clamp(0.02, 0.5))
}

/// The control points of a degree-n Bernstein curve's two parts split at s
/// (de Casteljau), as weights on its own control points: the curve on
/// [0, s] lies in the hull of the first n + 1, on [s, 1] of the rest.
fn split_points(n: usize, s: f64) -> Vec<Vec<(usize, f64)>> {
    // Left point k: Σ_j B_{j,k}(s)·c_j; right point k: Σ_j B_{j−k,n−k}(s)·c_j.
    let left = (0..=n).map(|k| basis(k, s).into_iter().enumerate().collect());
    let right = (0..=n).map(|k| {
        basis(n - k, s)
            .into_iter()
            .enumerate()
            .map(|(r, w)| (k + r, w))
            .collect()
    });
    left.chain(right).collect()
}

/// No corridor, no required arm length and the arm at rest at the start.
pub(crate) fn is_constant(setup: &Setup) -> bool {
    setup.start.arm_rate == 0.0
        && setup
            .legs
            .iter()
            .all(|g| g.corridor.is_none() && g.arm_at_end.is_none())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(c: &[f64], s: f64) -> f64 {
        basis(c.len() - 1, s)
            .iter()
            .zip(c)
            .map(|(b, c)| b * c)
            .sum()
    }

    #[test]
    fn the_split_points_are_the_two_parts_of_the_curve() {
        let n = 11;
        let c: Vec<f64> = (0..=n).map(|k| ((k * 7 % 5) as f64 - 2.0) * 0.3).collect();
        for s in [0.02, 0.3, 0.5] {
            let parts = split_points(n, s);
            let points = |range: std::ops::Range<usize>| -> Vec<f64> {
                parts[range]
                    .iter()
                    .map(|w| w.iter().map(|&(k, a)| a * c[k]).sum())
                    .collect()
            };
            let (left, right) = (points(0..n + 1), points(n + 1..2 * n + 2));
            for u in [0.0, 0.17, 0.5, 0.93, 1.0] {
                assert!((eval(&left, u) - eval(&c, u * s)).abs() < 1e-12);
                assert!((eval(&right, u) - eval(&c, s + u * (1.0 - s))).abs() < 1e-12);
            }
        }
    }
}
