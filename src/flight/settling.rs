//! Settling after a burst, measured as issue 10 asks: the xy error back
//! under 0.02 m *and* no oscillation above 0.02 m peak-to-peak over the
//! following 3 s. Clearance alone would call a vehicle that swings through
//! the corridor for ten seconds "recovered".

use super::StepRecord;

/// xy error bound, m.
pub const SETTLED_XY_M: f64 = 0.02;
/// Peak-to-peak bound per horizontal axis over the window, m.
pub const SETTLED_PP_M: f64 = 0.02;
/// Window that must stay quiet, s.
pub const SETTLED_WINDOW_S: f64 = 3.0;
/// From this long after the burst on, a swing through the reference is a
/// limit cycle: well past the 3 s settling target, and early enough that a
/// burst at the paper's corridor entrance still leaves that much log.
pub const LIMIT_CYCLE_AFTER_S: f64 = 5.0;

/// How a flight came back from a burst.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settling {
    /// Seconds from the burst until the first instant from which the next
    /// [`SETTLED_WINDOW_S`] keep xy error < [`SETTLED_XY_M`] and each
    /// horizontal error's peak-to-peak < [`SETTLED_PP_M`]. `None`: never
    /// within the log.
    pub settled_after_s: Option<f64>,
    /// Largest peak-to-peak of the horizontal error over any window of
    /// [`SETTLED_WINDOW_S`] that starts 1 s after the burst or later (a
    /// sustained oscillation shows here), m.
    pub max_late_pp_m: f64,
    /// Swings through the reference from [`LIMIT_CYCLE_AFTER_S`] after the
    /// burst on, on the horizontal axis that has most: each time the error
    /// goes from beyond +[`SETTLED_PP_M`]/2 to beyond −[`SETTLED_PP_M`]/2
    /// or back.
    pub late_swings: usize,
}

impl Settling {
    /// A limit cycle: a full swing (there and back) through the reference,
    /// wider than the settling bound, [`LIMIT_CYCLE_AFTER_S`] or more after
    /// the burst, whether or not it dies out later in the log. (It used to
    /// need "never settled within the log" as well, and so missed the 20 s
    /// swing of a 0.6–1.0 m sideways burst, which settles before the log
    /// ends: the sweep read 0.)
    pub fn limit_cycle(&self) -> bool {
        self.late_swings >= 2
    }
}

/// Measure `rows` (the flight's log, every control step) after a burst at
/// flight time `burst_t` (plant seconds; rows carry `t0` + that).
pub fn settling(rows: &[StepRecord], t0: f64, burst_t: f64) -> Settling {
    let after: Vec<(f64, f64, f64)> = rows
        .iter()
        .filter(|r| r.t - t0 >= burst_t)
        .filter_map(|r| {
            let s = r.truth?.state;
            Some((r.t - t0, s[0] - r.reference[0], s[1] - r.reference[1]))
        })
        .collect();
    settling_of(&after, burst_t)
}

/// [`settling`] of the samples `(t, x error, y error)` from the burst on.
pub fn settling_of(after: &[(f64, f64, f64)], burst_t: f64) -> Settling {
    let n = after.len();
    let mut settled_after_s = None;
    let mut max_late_pp_m: f64 = 0.0;
    // O(n · window): a few million steps for a whole flight's log.
    for i in 0..n {
        let (ti, _, _) = after[i];
        let end = ti + SETTLED_WINDOW_S;
        if after[n - 1].0 < end - 1e-9 {
            break;
        }
        let (mut xlo, mut xhi, mut ylo, mut yhi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let mut inside = true;
        for &(_, ex, ey) in after[i..].iter().take_while(|w| w.0 <= end + 1e-9) {
            xlo = xlo.min(ex);
            xhi = xhi.max(ex);
            ylo = ylo.min(ey);
            yhi = yhi.max(ey);
            inside &= ex.hypot(ey) < SETTLED_XY_M;
        }
        let pp = (xhi - xlo).max(yhi - ylo);
        if ti - burst_t >= 1.0 {
            max_late_pp_m = max_late_pp_m.max(pp);
        }
        if settled_after_s.is_none() && inside && pp < SETTLED_PP_M {
            settled_after_s = Some(ti - burst_t);
        }
    }
    let late = after
        .iter()
        .filter(|w| w.0 - burst_t >= LIMIT_CYCLE_AFTER_S);
    let late_swings = [|w: &(f64, f64, f64)| w.1, |w: &(f64, f64, f64)| w.2]
        .iter()
        .map(|axis| swings(late.clone().map(axis)))
        .max()
        .unwrap_or(0);
    Settling {
        settled_after_s,
        max_late_pp_m,
        late_swings,
    }
}

/// Crossings of `e` from beyond +h to beyond −h or back, h = half the bound.
fn swings(e: impl Iterator<Item = f64>) -> usize {
    let h = 0.5 * SETTLED_PP_M;
    let mut side = 0.0;
    let mut count = 0;
    for v in e {
        let s = if v > h {
            1.0
        } else if v < -h {
            -1.0
        } else {
            continue;
        };
        if side != 0.0 && s != side {
            count += 1;
        }
        side = s;
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples every 4 ms from the burst at 3 s to `end`, x error `f(t)`.
    fn flight(end: f64, f: impl Fn(f64) -> f64) -> Vec<(f64, f64, f64)> {
        (0..)
            .map(|k| 3.0 + k as f64 * 0.004)
            .take_while(|t| *t <= end)
            .map(|t| (t, f(t - 3.0), 0.0))
            .collect()
    }

    /// A swing like that of a 1.0 m sideways burst at 3 s (±4 m, 4.4 s
    /// period; here losing two thirds a cycle, so that it settles before the
    /// log ends): a limit cycle all the same.
    #[test]
    fn a_long_swing_that_dies_out_late_is_a_limit_cycle() {
        let w = 2.0 * std::f64::consts::PI / 4.4;
        let s = settling_of(
            &flight(35.0, |t| 4.0 * (-0.25 * t).exp() * (w * t).cos()),
            3.0,
        );
        assert!(s.settled_after_s.is_some(), "it does settle in the log");
        assert!(s.limit_cycle(), "{s:?}");
        assert!(s.late_swings >= 4);
    }

    /// A burst that decays without crossing, or rings out within 2 s, is
    /// no limit cycle however slowly it approaches.
    #[test]
    fn a_one_sided_return_or_a_quick_ring_is_no_limit_cycle() {
        let slow = settling_of(&flight(20.0, |t| 0.5 * (-0.4 * t).exp()), 3.0);
        assert!(!slow.limit_cycle() && slow.late_swings == 0, "{slow:?}");
        assert!(slow.settled_after_s.unwrap() > 3.0);
        let ring = settling_of(
            &flight(20.0, |t| 0.3 * (-3.0 * t).exp() * (8.0 * t).cos()),
            3.0,
        );
        assert!(!ring.limit_cycle(), "{ring:?}");
        assert!(ring.settled_after_s.unwrap() < 1.5);
        // A steady 2 cm oscillation: never settles, and a limit cycle.
        let cycle = settling_of(&flight(20.0, |t| 0.02 * (3.0 * t).sin()), 3.0);
        assert!(cycle.limit_cycle() && cycle.settled_after_s.is_none());
    }
}
