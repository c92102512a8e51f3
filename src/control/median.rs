//! Running median of the last `w` inputs per channel (seed Fig. 6, "A–F").
//!
//! A median of an odd window `w` removes isolated spikes (noise that got
//! through the MPC) but delays a ramp by `(w − 1)/2` samples: 2 position
//! steps = 40 ms for `w = 5` at 50 Hz. That delay is outside the MPC's model,
//! which is why the filter is off by default.

/// Median filter over `N` channels.
#[derive(Debug, Clone)]
pub struct MedianFilter<const N: usize> {
    window: usize,
    history: Vec<[f64; N]>,
    next: usize,
}

impl<const N: usize> MedianFilter<N> {
    /// `window` ≥ 1 (1 passes values through).
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            history: Vec::with_capacity(window.max(1)),
            next: 0,
        }
    }

    pub fn window(&self) -> usize {
        self.window
    }

    /// Delay of a ramp through the filter, in samples.
    pub fn delay_samples(&self) -> f64 {
        (self.window as f64 - 1.0) / 2.0
    }

    /// Push one sample and return the median of what the window holds
    /// (fewer samples at the start: the median of those).
    pub fn apply(&mut self, x: [f64; N]) -> [f64; N] {
        if self.history.len() < self.window {
            self.history.push(x);
        } else {
            self.history[self.next] = x;
        }
        self.next = (self.next + 1) % self.window;
        let k = self.history.len();
        let mut out = [0.0; N];
        let mut col = [0.0; 64];
        for (c, o) in out.iter_mut().enumerate() {
            let col = &mut col[..k.min(64)];
            for (dst, h) in col.iter_mut().zip(&self.history) {
                *dst = h[c];
            }
            col.sort_by(f64::total_cmp);
            *o = if k % 2 == 1 {
                col[k / 2]
            } else {
                0.5 * (col[k / 2 - 1] + col[k / 2])
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removes_a_spike_and_delays_a_ramp_by_half_the_window() {
        let mut f = MedianFilter::<1>::new(5);
        let input = [0.0, 0.0, 0.0, 9.0, 0.0, 0.0, 0.0];
        let out: Vec<f64> = input.iter().map(|v| f.apply([*v])[0]).collect();
        assert!(out.iter().all(|v| *v == 0.0), "{out:?}");
        let mut f = MedianFilter::<1>::new(5);
        let ramp: Vec<f64> = (0..10).map(|i| f.apply([i as f64])[0]).collect();
        // Once the window is full the output lags by (5 − 1)/2 = 2 samples.
        for (i, v) in ramp.iter().enumerate().skip(4) {
            assert_eq!(*v, i as f64 - 2.0);
        }
        assert_eq!(f.delay_samples(), 2.0);
    }
}
