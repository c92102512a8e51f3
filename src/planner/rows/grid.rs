//! Rows checked on the verification grid rather than on control points.

use super::corridor::corridor_row;
use super::{Ineq, Row, GRID_ROW_MARGIN};
use crate::planner::bernstein::{basis, binom, falling};
use crate::planner::error::Limit;
use crate::planner::poly::PolySeg;
use crate::planner::problem::Setup;
use nalgebra::Vector3;

/// A row `grid_refinement` added at one instant of one leg: where the
/// check found a breach. Trial timings of the automatic timing start from
/// the previous trial's rows (at the same normalized time), so that each
/// solve does not rediscover them a round at a time. Any such row holds for
/// every plan that keeps its limit at that instant, so starting with it
/// loses no plan that keeps every limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GridRow {
    pub leg: usize,
    /// Channel of `grid_refinement` (0..6 velocity, acceleration; 6 cruise
    /// speed; 7..10 corridor samples).
    pub channel: usize,
    /// Normalized time on the leg, 0..1.
    pub s: f64,
    /// Sign of the value bounded.
    pub sign: f64,
}

/// Rows checked on the verification grid rather than on control points,
/// added at each local worst breach ("solve, check, add"):
/// - per-axis velocity and acceleration (and a leg's cruise speed along it):
///   the control polygon of a rest-to-rest degree-7 piece overstates its
///   peak speed about threefold, so a hull bound would cost much time;
/// - the corridor in `Samples` mode, where the paper's h points only hold
///   at those instants.
///
/// `None` when nothing is broken. `seen` keeps rows from being added twice.
pub(crate) fn grid_refinement(
    setup: &Setup,
    durations: &[f64],
    x: &[f64],
    kinematic: bool,
    seen: &mut std::collections::HashSet<(usize, usize, usize)>,
) -> Option<Vec<(Ineq, GridRow)>> {
    let np1 = setup.np1();
    let v = setup.vehicle;
    let mut extra = Vec::new();
    let mut broken = false;
    for (i, g) in setup.legs.iter().enumerate() {
        let samples_corridor = g.corridor.filter(|c| setup.samples_for(c).is_some());
        if !kinematic && samples_corridor.is_none() {
            continue;
        }
        let t = durations[i];
        let control: [Vec<f64>; 4] =
            std::array::from_fn(|d| x[setup.var(i, d, 0)..][..np1].to_vec());
        let poly = PolySeg::new(0.0, t, &control, 2);
        let steps = grid_steps(setup, t);
        let grid = |j: usize| j as f64 / steps as f64;
        // Channels: 0..3 velocity, 3..6 acceleration per axis, 6 cruise
        // speed along the leg, 7..10 corridor per axis. Each gives (value,
        // bound) at s; both signs are covered by |value|.
        let mut channels: Vec<usize> = Vec::new();
        if kinematic {
            channels.extend(0..6);
            if g.speed.is_some() {
                channels.push(6);
            }
        }
        if samples_corridor.is_some() {
            channels.extend(7..10);
        }
        for ch in channels {
            let eval = |s: f64| -> (f64, f64) {
                match ch {
                    0..=2 => {
                        let vb = g.speed.map_or(v.limits.velocity_max[ch], |sp| {
                            sp.min(v.limits.velocity_max[ch])
                        });
                        (poly.value(ch, 1, s), vb)
                    }
                    3..=5 => (poly.value(ch - 3, 2, s), v.limits.acceleration_max[ch - 3]),
                    6 => {
                        let vel: f64 = (0..3).map(|a| g.dir[a] * poly.value(a, 1, s)).sum();
                        (vel, g.speed.unwrap_or(f64::INFINITY))
                    }
                    _ => {
                        let r = Vector3::new(
                            poly.value(0, 0, s),
                            poly.value(1, 0, s),
                            poly.value(2, 0, s),
                        );
                        let d = g.lateral * (r - g.from);
                        let l = poly.value(3, 0, s);
                        let c = samples_corridor.expect("corridor channel");
                        // |d_a| + l ≤ δ  ⇔  |d_a| ≤ δ − l.
                        (d[ch - 7], c.half_width - l)
                    }
                }
            };
            if ch < 6 && hull_within(&control[ch % 3], 1 + ch / 3, t, eval(0.0).1) {
                // No grid point can break a bound its control polygon keeps.
                continue;
            }
            let vals: Vec<(f64, f64)> = (0..=steps).map(|j| eval(grid(j))).collect();
            let excess = |j: usize| vals[j].0.abs() - vals[j].1;
            let any_broken = (0..=steps).any(|j| excess(j) > vals[j].1.abs() * 1e-9 + 1e-12);
            if !any_broken {
                continue;
            }
            broken = true;
            // Rows at every local maximum of |value| close to its bound, so
            // that neighbouring peaks do not need a round each.
            #[allow(clippy::needless_range_loop)] // j is also a grid index
            for j in 0..=steps {
                let e = excess(j);
                let near = e > -0.02 * vals[j].1.abs();
                let left = if j > 0 {
                    excess(j - 1)
                } else {
                    f64::NEG_INFINITY
                };
                let right = if j < steps {
                    excess(j + 1)
                } else {
                    f64::NEG_INFINITY
                };
                if !(near && e >= left && e > right) {
                    continue;
                }
                let sign = vals[j].0.signum();
                // A bound that binds at one grid point flattens the curve
                // into a plateau whose edges bulge next: the neighbours go
                // in with it rather than a round later.
                for jj in j.saturating_sub(NEIGHBOURS)..=(j + NEIGHBOURS).min(steps) {
                    if !seen.insert((i, ch, jj)) {
                        continue;
                    }
                    let s = grid(jj);
                    if let Some(row) = grid_row(setup, durations, i, ch, s, sign) {
                        let g = GridRow {
                            leg: i,
                            channel: ch,
                            s,
                            sign,
                        };
                        extra.push((row, g));
                    }
                }
            }
        }
    }
    (broken && !extra.is_empty()).then_some(extra)
}

/// Whether the derivative of order `k` (1 or 2) of the Bernstein curve
/// `c` on a leg of duration `t` stays within ±`bound` for every t: its
/// control points (the k-th differences, scaled) do.
fn hull_within(c: &[f64], k: usize, t: f64, bound: f64) -> bool {
    let n = c.len() - 1;
    if n < k {
        return true;
    }
    let scale = falling(n, k) / t.powi(k as i32);
    (0..=n - k).all(|i| {
        let d = if k == 1 {
            c[i + 1] - c[i]
        } else {
            c[i + 2] - 2.0 * c[i + 1] + c[i]
        };
        (d * scale).abs() <= bound
    })
}

/// Grid points on either side of a breach that get a row with it.
const NEIGHBOURS: usize = 1;

/// Steps of the verification grid on a leg of duration `t`.
pub(crate) fn grid_steps(setup: &Setup, t: f64) -> usize {
    (t / setup.cfg.verify_step).ceil().max(1.0) as usize
}

/// The row of `grid_refinement`'s channel `ch` at normalized time `s` of
/// leg `i`, bounding the value of sign `sign`; `None` for a corridor axis
/// the leg runs along.
pub(crate) fn grid_row(
    setup: &Setup,
    durations: &[f64],
    i: usize,
    ch: usize,
    s: f64,
    sign: f64,
) -> Option<Ineq> {
    let g = &setup.legs[i];
    let v = setup.vehicle;
    let t = durations[i];
    match ch {
        0..=6 => {
            let order = if (3..=5).contains(&ch) { 2 } else { 1 };
            let dims: Vec<(usize, f64)> = match ch {
                0..=2 => vec![(ch, 1.0)],
                3..=5 => vec![(ch - 3, 1.0)],
                _ => (0..3).map(|a| (a, g.dir[a])).collect(),
            };
            let bound = match ch {
                0..=2 => g.speed.map_or(v.limits.velocity_max[ch], |sp| {
                    sp.min(v.limits.velocity_max[ch])
                }),
                3..=5 => v.limits.acceleration_max[ch - 3],
                _ => g.speed?,
            };
            Some(kinematic_row(setup, i, t, s, order, &dims, sign, bound))
        }
        _ => {
            let c = g.corridor.filter(|c| setup.samples_for(c).is_some())?;
            corridor_row(
                setup,
                i,
                &basis(setup.degree, s),
                c.half_width,
                ch - 7,
                sign,
            )
        }
    }
}

/// Opening stretch of the first leg (s) on which a start inside the rows'
/// tightening is bounded by the limit itself (`kinematic_row`): about as
/// long as a plan at its limit takes to turn away from it.
const START_RELAX_S: f64 = 0.3;

/// The start state's derivative `order` (1 velocity, 2 acceleration) on
/// axis `dim`.
fn start_derivative(setup: &Setup, dim: usize, order: usize) -> f64 {
    match order {
        1 => setup.start.vel[dim],
        2 => setup.start.acc[dim],
        _ => 0.0,
    }
}

/// sign·Σ_dims w·x_dim^{(order)}(s) ≤ bound at one instant, written on the
/// differenced control points (scaled by T^order/(n!/(n−order)!)).
#[allow(clippy::too_many_arguments)]
fn kinematic_row(
    setup: &Setup,
    leg: usize,
    t: f64,
    s: f64,
    order: usize,
    dims: &[(usize, f64)],
    sign: f64,
    bound: f64,
) -> Ineq {
    let n = setup.degree;
    let b = basis(n - order, s);
    let scale = t.powi(order as i32) / falling(n, order);
    // Coefficient of control point k: Σ_r b_r·Δ^order[r][k], where row r of
    // the difference operator is (−1)^(order−j)·C(order, j) at k = r + j.
    let mut coef = vec![0.0; n + 1];
    for (r, br) in b.iter().enumerate() {
        for j in 0..=order {
            let sign = if (order - j) % 2 == 0 { 1.0 } else { -1.0 };
            coef[r + j] += br * sign * binom(order, j);
        }
    }
    let mut e = Vec::with_capacity(dims.len() * (n + 1));
    for &(dim, w) in dims {
        if w == 0.0 {
            continue;
        }
        for (k, ck) in coef.iter().enumerate() {
            if *ck != 0.0 {
                e.push((setup.var(leg, dim, k), sign * w * ck));
            }
        }
    }
    // A start within (twice) the tightening of a bound (a re-plan from a
    // reference flying at its velocity limit, still rising by 1e-4 before
    // it turns) cannot keep the tightened row at first: on the first leg's
    // opening stretch the row holds at the limit itself, which the
    // verification checks as always. Tightened, the QP had no solution for
    // any timing.
    let opening = leg == 0 && s * t < START_RELAX_S;
    let start = || -> f64 {
        dims.iter()
            .map(|&(dim, w)| sign * w * start_derivative(setup, dim, order))
            .sum()
    };
    let tight = if opening && start() > bound * (1.0 - 2.0 * GRID_ROW_MARGIN) {
        0.0
    } else {
        GRID_ROW_MARGIN
    };
    let bound = bound * scale;
    Ineq {
        row: Row {
            entries: e,
            rhs: bound * (1.0 - tight),
        },
        bound,
        leg,
        limit: if order == 2 {
            Limit::Acceleration
        } else {
            Limit::Velocity
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The control-polygon test `grid_refinement` skips a channel on: when
    /// it passes, the derivative keeps the bound at every sampled instant;
    /// it fails for a bound the derivative itself breaks.
    #[test]
    fn a_hull_within_its_bound_keeps_the_derivative_within_it() {
        let c = vec![0.0, 0.1, 0.5, 1.2, 2.0, 2.6, 2.9, 3.0];
        let t = 2.0;
        let zero = || vec![0.0; c.len()];
        let poly = PolySeg::new(0.0, t, &[c.clone(), zero(), zero(), zero()], 2);
        for k in 1..=2 {
            let peak = (0..=1000)
                .map(|j| poly.value(0, k, j as f64 / 1000.0).abs())
                .fold(0.0f64, f64::max);
            assert!(!hull_within(&c, k, t, 0.99 * peak), "order {k}");
            // The polygon overstates the peak: a bound just above the peak
            // can fail the test, one above every control point passes it.
            let hull = (1..=20)
                .map(|m| peak * (1.0 + 0.1 * m as f64))
                .find(|&b| hull_within(&c, k, t, b))
                .expect("a bound the polygon keeps");
            assert!(hull >= peak, "order {k}: {hull} < {peak}");
        }
        // Exactly the largest scaled difference: 7·0.8/2 (velocity), 7·6·0.3/4.
        for (k, edge) in [(1, 7.0 * 0.8 / 2.0), (2, 42.0 * 0.3 / 4.0)] {
            assert!(hull_within(&c, k, t, edge + 1e-12), "order {k}");
            assert!(!hull_within(&c, k, t, edge - 1e-9), "order {k}");
        }
    }
}
