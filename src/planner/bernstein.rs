//! Bernstein-basis algebra on normalized time s ∈ [0, 1]: binomials, basis
//! values, finite-difference operators (derivatives of the control points)
//! and the exact Gram matrices that make the snap cost a closed form.

/// Binomial coefficient C(n, k) as f64 (exact for the small n used here).
pub fn binom(n: usize, k: usize) -> f64 {
    if k > n {
        return 0.0;
    }
    let k = k.min(n - k);
    (0..k).fold(1.0, |acc, j| acc * (n - j) as f64 / (j + 1) as f64)
}

/// n!/(n−k)!: the factor a k-th derivative of a degree-n Bernstein
/// polynomial picks up in front of its k-times differenced control points.
pub fn falling(n: usize, k: usize) -> f64 {
    (0..k).map(|j| (n - j) as f64).product()
}

/// The k-th forward difference operator on n+1 control points, as an
/// (n−k+1)×(n+1) dense row-major matrix: row i holds Σ_j (−1)^{k−j} C(k,j)
/// at column i + j.
pub fn difference(n: usize, k: usize) -> Vec<Vec<f64>> {
    let rows = n + 1 - k.min(n + 1);
    (0..rows)
        .map(|i| {
            let mut r = vec![0.0; n + 1];
            for j in 0..=k {
                let sign = if (k - j) % 2 == 0 { 1.0 } else { -1.0 };
                r[i + j] = sign * binom(k, j);
            }
            r
        })
        .collect()
}

/// Coefficients on the n+1 control points of the k-th derivative with
/// respect to s at s = 0 (`at_end` false) or s = 1 (true).
pub fn endpoint_derivative(n: usize, k: usize, at_end: bool) -> Vec<f64> {
    let mut r = vec![0.0; n + 1];
    if k > n {
        return r;
    }
    let f = falling(n, k);
    let off = if at_end { n - k } else { 0 };
    for j in 0..=k {
        let sign = if (k - j) % 2 == 0 { 1.0 } else { -1.0 };
        r[off + j] = f * sign * binom(k, j);
    }
    r
}

/// The degree-n Bernstein basis values at s.
pub fn basis(n: usize, s: f64) -> Vec<f64> {
    (0..=n)
        .map(|i| binom(n, i) * s.powi(i as i32) * (1.0 - s).powi((n - i) as i32))
        .collect()
}

/// Gram matrix of the degree-m Bernstein basis on [0, 1]:
/// ∫ B_i B_j ds = C(m,i) C(m,j) / ((2m+1) C(2m, i+j)).
pub fn gram(m: usize) -> Vec<Vec<f64>> {
    (0..=m)
        .map(|i| {
            (0..=m)
                .map(|j| binom(m, i) * binom(m, j) / ((2 * m + 1) as f64 * binom(2 * m, i + j)))
                .collect()
        })
        .collect()
}

/// Exact Hessian H (dense, (n+1)²) with cᵀHc = ∫₀ᵀ (dᵏp/dtᵏ)² dt for a
/// degree-n segment of duration T: T^{1−2k}·(n!/(n−k)!)²·Δₖᵀ G_{n−k} Δₖ.
pub fn derivative_energy(n: usize, k: usize, duration: f64) -> Vec<Vec<f64>> {
    let mut h = vec![vec![0.0; n + 1]; n + 1];
    if k > n {
        return h;
    }
    let d = difference(n, k);
    let g = gram(n - k);
    let scale = falling(n, k).powi(2) * duration.powi(1 - 2 * k as i32);
    let m = n - k;
    // H = scale · Dᵀ G D.
    let mut gd = vec![vec![0.0; n + 1]; m + 1];
    for a in 0..=m {
        for c in 0..=n {
            gd[a][c] = (0..=m).map(|b| g[a][b] * d[b][c]).sum();
        }
    }
    for r in 0..=n {
        for c in 0..=n {
            h[r][c] = scale * (0..=m).map(|a| d[a][r] * gd[a][c]).sum::<f64>();
        }
    }
    h
}

/// Power-basis coefficients (in s) of a Bernstein polynomial: p(s) = Σ a_j s^j.
pub fn to_power(control: &[f64]) -> Vec<f64> {
    let n = control.len().saturating_sub(1);
    // a_j = C(n, j) Σ_{i≤j} (−1)^{j−i} C(j, i) c_i.
    (0..control.len())
        .map(|j| {
            let s: f64 = (0..=j)
                .map(|i| {
                    let sign = if (j - i) % 2 == 0 { 1.0 } else { -1.0 };
                    sign * binom(j, i) * control[i]
                })
                .sum();
            binom(n, j) * s
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫₀¹ (p^{(k)}(s))² ds by Gauss–Legendre-free brute force (fine Simpson).
    fn numeric_energy(c: &[f64], k: usize, duration: f64) -> f64 {
        let seg = crate::planner::Segment {
            t0: 0.0,
            duration,
            control: [c.to_vec(), c.to_vec(), c.to_vec(), c.to_vec()],
        };
        let m = 2000;
        let h = duration / m as f64;
        let f = |i: usize| seg.eval_dim(0, i as f64 / m as f64, k).powi(2);
        let mut s = f(0) + f(m);
        for i in 1..m {
            s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i);
        }
        s * h / 3.0
    }

    #[test]
    fn closed_form_energy_matches_quadrature() {
        let c = [0.3, -1.0, 2.0, 0.5, 0.1, -0.7, 1.2, 0.4];
        for (k, t) in [(4, 2.0), (2, 0.7), (3, 3.1)] {
            let h = derivative_energy(7, k, t);
            let exact: f64 = (0..8)
                .map(|i| (0..8).map(|j| c[i] * h[i][j] * c[j]).sum::<f64>())
                .sum();
            let num = numeric_energy(&c, k, t);
            assert!(
                (exact - num).abs() < 1e-8 * num.abs().max(1.0),
                "{exact} vs {num}"
            );
        }
    }

    #[test]
    fn endpoint_derivatives_and_power_basis_agree_with_evaluation() {
        let c = [0.3, -1.0, 2.0, 0.5, 0.1, -0.7, 1.2, 0.4];
        let seg = crate::planner::Segment {
            t0: 0.0,
            duration: 1.0,
            control: [c.to_vec(), c.to_vec(), c.to_vec(), c.to_vec()],
        };
        for k in 0..5 {
            for end in [false, true] {
                let w = endpoint_derivative(7, k, end);
                let v: f64 = w.iter().zip(&c).map(|(a, b)| a * b).sum();
                let s = if end { 1.0 } else { 0.0 };
                assert!((v - seg.eval_dim(0, s, k)).abs() < 1e-9);
            }
        }
        let a = to_power(&c);
        let s: f64 = 0.37;
        let p: f64 = a
            .iter()
            .enumerate()
            .map(|(j, x)| x * s.powi(j as i32))
            .sum();
        assert!((p - seg.eval_dim(0, s, 0)).abs() < 1e-12);
        let b: f64 = basis(7, s).iter().zip(&c).map(|(x, y)| x * y).sum();
        assert!((b - p).abs() < 1e-12);
    }
}
