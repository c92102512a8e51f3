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
}

impl Settling {
    /// A limit cycle: not settled, and still oscillating beyond the bound
    /// well after the burst.
    pub fn limit_cycle(&self) -> bool {
        self.settled_after_s.is_none() && self.max_late_pp_m > SETTLED_PP_M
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
    Settling {
        settled_after_s,
        max_late_pp_m,
    }
}
