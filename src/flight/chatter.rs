//! Actuator chatter, measured as issue 10 item 6 asks: what the sensor
//! noise does to the motor commands (jitter about their own short average,
//! as a share of the motors' range) and whether a torque carries a tone.
//! `examples/control_chatter` prints these per flight window; the tests
//! hold the default controller to them.

/// rms of `x` minus its centred moving average of `n` samples (odd `n`
/// works best): the fast part of a command, which the vehicle does not fly
/// but the ESCs and motors must follow.
pub fn jitter(x: &[f64], n: usize) -> f64 {
    let h = n / 2;
    let mut sum = 0.0;
    let mut count = 0;
    for i in h..x.len().saturating_sub(h) {
        let avg = x[i - h..=i + h].iter().sum::<f64>() / (2 * h + 1) as f64;
        sum += (x[i] - avg).powi(2);
        count += 1;
    }
    (sum / count.max(1) as f64).sqrt()
}

/// rms of `x` about its mean.
pub fn rms(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len().max(1) as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

/// Power spectrum of `x` sampled every `dt` (plain DFT, mean removed):
/// (frequency Hz, power) for bins 1 .. n/2.
pub fn power_spectrum(x: &[f64], dt: f64) -> Vec<(f64, f64)> {
    let n = x.len();
    let m = x.iter().sum::<f64>() / n.max(1) as f64;
    (1..n / 2)
        .map(|k| {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, v) in x.iter().enumerate() {
                let a = -2.0 * std::f64::consts::PI * (k * i) as f64 / n as f64;
                re += (v - m) * a.cos();
                im += (v - m) * a.sin();
            }
            (k as f64 / (n as f64 * dt), re * re + im * im)
        })
        .collect()
}

/// A spectrum's peak: (frequency, peak power / median power) over the bins
/// in `[f_lo, f_hi)` Hz. A tone stands orders of magnitude above the
/// median; broadband noise a few times.
pub fn peak(spectrum: &[(f64, f64)], f_lo: f64, f_hi: f64) -> (f64, f64) {
    let band: Vec<(f64, f64)> = spectrum
        .iter()
        .copied()
        .filter(|(f, _)| *f >= f_lo && *f < f_hi)
        .collect();
    let (fpk, ppk) = band
        .iter()
        .copied()
        .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    let mut sorted: Vec<f64> = band.iter().map(|(_, v)| *v).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted
        .get(sorted.len() / 2)
        .copied()
        .unwrap_or(0.0)
        .max(1e-300);
    (fpk, ppk / median)
}

/// Share of a spectrum's power above `f` Hz.
pub fn share_above(spectrum: &[(f64, f64)], f: f64) -> f64 {
    let total: f64 = spectrum.iter().map(|(_, v)| v).sum();
    let above: f64 = spectrum
        .iter()
        .filter(|(fr, _)| *fr > f)
        .map(|(_, v)| v)
        .sum();
    above / total.max(1e-300)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tone_stands_out_and_a_moving_average_removes_a_slow_signal() {
        let dt = 0.004;
        let x: Vec<f64> = (0..450)
            .map(|i| {
                let t = i as f64 * dt;
                (2.0 * std::f64::consts::PI * 4.4 * t).sin()
                    + 0.01 * ((i * 7919 % 101) as f64 / 101.0 - 0.5)
            })
            .collect();
        let s = power_spectrum(&x, dt);
        let (f, ratio) = peak(&s, 2.0, 20.0);
        assert!((f - 4.4).abs() < 0.6 && ratio > 1e3, "{f} Hz, {ratio}");
        assert!(share_above(&s, 5.0) < 0.5);
        let slow: Vec<f64> = (0..450).map(|i| 1.0 + 1e-3 * i as f64).collect();
        assert!(jitter(&slow, 25) < 1e-12);
        assert!((rms(&[1.0, -1.0, 1.0, -1.0]) - 1.0).abs() < 1e-12);
    }
}
