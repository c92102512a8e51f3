//! Arm rows: length within [l_min, l_max] and |l̇| ≤ rate_max on the arm's
//! control points (and their first differences), so for every t.

use super::{Ineq, Row, LENGTH_MARGIN, RATE_MARGIN};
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
    for k in 0..=n {
        let c = setup.var(i, 3, k);
        let m = if pinned(k) { 0.0 } else { LENGTH_MARGIN };
        push(&mut out, i, Limit::ArmRange, vec![(c, 1.0)], v.arm.max, m);
        push(&mut out, i, Limit::ArmRange, vec![(c, -1.0)], -v.arm.min, m);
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

/// No corridor, no required arm length and the arm at rest at the start.
pub(crate) fn is_constant(setup: &Setup) -> bool {
    setup.start.arm_rate == 0.0
        && setup
            .legs
            .iter()
            .all(|g| g.corridor.is_none() && g.arm_at_end.is_none())
}
