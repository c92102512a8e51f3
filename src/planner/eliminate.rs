//! The QP's equalities eliminated by construction: each equality row is
//! solved for one control point (its "pivot") in terms of the others, so
//! the solver only sees the free control points and the inequalities.
//!
//! The planner's equalities (start state, waypoints, continuity of
//! derivatives 0..4, rest at holds and at the end) tie the last control
//! points of one segment to the first ones of the next: solved in the order
//! they are written, each row has one new control point to pivot on and the
//! rest of it already expressed through free ones. The result is x = x₀ + N z
//! with z the free control points (for degree ≥ 9 each pivot depends only
//! on free points of the segment before it, so N stays local and sparse).
//! Clarabel then factors a KKT system without the 2 300 equality rows of a
//! 100-leg mission, and the solution meets the equalities exactly instead of
//! to solver tolerance.
//!
//! Rows that leave no new control point to pivot on (dependent or
//! contradictory equalities), or an elimination that would fill in or
//! magnify coefficients too much, give `None`: the caller then solves the
//! full problem as before, with its diagnostics.

use super::rows::Row;
use clarabel::algebra::CscMatrix;

/// Terms of one expression beyond which the elimination is given up (a
/// long chain of pivots, as degree 7 or 8 over many legs would build).
const MAX_TERMS: usize = 48;
/// Largest coefficient accepted in an expression: beyond it the reduced
/// problem would be worse conditioned than the full one.
const MAX_COEF: f64 = 1e6;

/// x_j = offset_j + Σ (coefficient · z_free) for every original variable.
pub(crate) struct Elimination {
    offset: Vec<f64>,
    /// Per original variable: (free index, coefficient).
    terms: Vec<Vec<(usize, f64)>>,
    /// The original variable of each free index.
    free_vars: Vec<usize>,
    pub n_free: usize,
}

/// An affine expression in original (still free) variables.
#[derive(Clone, Default)]
struct Affine {
    c: f64,
    terms: Vec<(usize, f64)>,
}

/// Finite and not above `MAX_COEF` in size (NaN is not acceptable).
fn acceptable(coef: f64) -> bool {
    coef.is_finite() && coef.abs() <= MAX_COEF
}

fn add_term(terms: &mut Vec<(usize, f64)>, var: usize, coef: f64) {
    match terms.iter_mut().find(|(v, _)| *v == var) {
        Some((_, a)) => *a += coef,
        None => terms.push((var, coef)),
    }
}

impl Elimination {
    /// Eliminate `eqs` (in their order) from `n` variables.
    pub fn new(n: usize, eqs: &[Row]) -> Option<Self> {
        let mut expr: Vec<Option<Affine>> = vec![None; n];
        // For a free variable: the pivots whose expression mentions it.
        let mut users: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut acc: Vec<(usize, f64)> = Vec::new();
        for row in eqs {
            acc.clear();
            let mut rhs = row.rhs;
            for &(j, a) in &row.entries {
                match &expr[j] {
                    Some(e) => {
                        rhs -= a * e.c;
                        for &(v, b) in &e.terms {
                            add_term(&mut acc, v, a * b);
                        }
                    }
                    None => add_term(&mut acc, j, a),
                }
            }
            let big = acc.iter().fold(0.0f64, |m, t| m.max(t.1.abs()));
            acc.retain(|t| t.1.abs() > 1e-12 * big);
            // The latest control point in the row: the one the row is
            // written to determine (see the module comment).
            let &(p, bp) = acc.iter().max_by_key(|t| t.0)?;
            if bp.abs() < 1e-9 * big {
                return None;
            }
            let e = Affine {
                c: rhs / bp,
                terms: acc
                    .iter()
                    .filter(|t| t.0 != p)
                    .map(|&(v, a)| (v, -a / bp))
                    .collect(),
            };
            // Earlier pivots that used p as a free variable: substitute.
            for u in std::mem::take(&mut users[p]) {
                let eu = expr[u].as_mut().expect("a user is a pivot");
                let Some(k) = eu.terms.iter().position(|t| t.0 == p) else {
                    continue;
                };
                let (_, g) = eu.terms.swap_remove(k);
                eu.c += g * e.c;
                for &(v, b) in &e.terms {
                    add_term(&mut eu.terms, v, g * b);
                    if !users[v].contains(&u) {
                        users[v].push(u);
                    }
                }
                if eu.terms.len() > MAX_TERMS {
                    return None;
                }
            }
            if e.terms.len() > MAX_TERMS || e.terms.iter().any(|t| !acceptable(t.1)) {
                return None;
            }
            for &(v, _) in &e.terms {
                users[v].push(p);
            }
            expr[p] = Some(e);
        }
        let mut free_index = vec![usize::MAX; n];
        let mut free_vars = Vec::new();
        for (j, e) in expr.iter().enumerate() {
            if e.is_none() {
                free_index[j] = free_vars.len();
                free_vars.push(j);
            }
        }
        let n_free = free_vars.len();
        let mut offset = vec![0.0; n];
        let mut terms = Vec::with_capacity(n);
        for (j, e) in expr.into_iter().enumerate() {
            match e {
                None => terms.push(vec![(free_index[j], 1.0)]),
                Some(e) => {
                    if e.terms.iter().any(|t| !acceptable(t.1)) || !e.c.is_finite() {
                        return None;
                    }
                    offset[j] = e.c;
                    terms.push(
                        e.terms
                            .into_iter()
                            .filter(|t| t.1 != 0.0)
                            .map(|(v, a)| (free_index[v], a))
                            .collect(),
                    );
                }
            }
        }
        Some(Self {
            offset,
            terms,
            free_vars,
            n_free,
        })
    }

    /// Only the equalities that pin a control point to a value once the
    /// points pinned before them are known (start state, waypoints, rest at
    /// the end and at holds: each such row, in the order written, has one
    /// unknown left); the other rows stay equalities, returned by index.
    /// Every pinned point is a constant and every free one maps to itself,
    /// so nothing fills in: the solver sees the same sparse rows, fewer of
    /// them, on fewer columns. `None` (the full problem then) on a row left
    /// without unknowns, i.e. dependent or contradictory equalities.
    pub fn pinned(n: usize, eqs: &[Row]) -> Option<(Self, Vec<usize>)> {
        let mut value: Vec<Option<f64>> = vec![None; n];
        let mut kept = Vec::new();
        for (i, row) in eqs.iter().enumerate() {
            let mut rhs = row.rhs;
            let mut unknowns = row.entries.iter().filter(|&&(j, a)| match value[j] {
                Some(v) => {
                    rhs -= a * v;
                    false
                }
                None => a != 0.0,
            });
            let first = unknowns.next().copied();
            let more = unknowns.next().is_some();
            match (first, more) {
                (None, _) => return None,
                (Some((j, a)), false) => {
                    let v = rhs / a;
                    if !v.is_finite() {
                        return None;
                    }
                    value[j] = Some(v);
                }
                (Some(_), true) => kept.push(i),
            }
        }
        let mut offset = vec![0.0; n];
        let mut terms = Vec::with_capacity(n);
        let mut free_vars = Vec::new();
        for (j, v) in value.into_iter().enumerate() {
            match v {
                Some(v) => {
                    offset[j] = v;
                    terms.push(vec![]);
                }
                None => {
                    terms.push(vec![(free_vars.len(), 1.0)]);
                    free_vars.push(j);
                }
            }
        }
        let n_free = free_vars.len();
        Some((
            Self {
                offset,
                terms,
                free_vars,
                n_free,
            },
            kept,
        ))
    }

    /// Measure the free variables from `x_ref` (z = 0 is then the point
    /// that agrees with `x_ref` on them). With z = 0 at x_ref = 0 the
    /// pivots alone carry the waypoints, which makes the cost at z = 0
    /// millions of times the optimum's: the solver's relative gap
    /// tolerance would then allow a visibly worse plan.
    pub fn recenter(&mut self, x_ref: &[f64]) {
        // A free variable is its offset plus its z: z_ref is the deviation.
        let z_ref: Vec<f64> = self
            .free_vars
            .iter()
            .map(|&j| x_ref[j] - self.offset[j])
            .collect();
        self.offset = self.expand(&z_ref);
    }

    /// The original variables for free values `z`.
    pub fn expand(&self, z: &[f64]) -> Vec<f64> {
        self.offset
            .iter()
            .zip(&self.terms)
            .map(|(c, t)| c + t.iter().map(|&(k, a)| a * z[k]).sum::<f64>())
            .collect()
    }

    /// ½xᵀPx + qᵀx in z (constant dropped): Nᵀ P N (upper triangle) and
    /// Nᵀ(P x₀ + q). `p` is the upper triangle of a symmetric matrix; its
    /// columns are taken `block` at a time and each block's contribution
    /// summed densely over the few free variables it reaches.
    pub fn project_cost(
        &self,
        p: &CscMatrix<f64>,
        q: &[f64],
        block: usize,
    ) -> (CscMatrix<f64>, Vec<f64>) {
        let mut qz = vec![0.0; self.n_free];
        for (j, &qj) in q.iter().enumerate() {
            if qj != 0.0 {
                for &(k, a) in &self.terms[j] {
                    qz[k] += a * qj;
                }
            }
        }
        let mut trip: Vec<(usize, usize, f64)> = Vec::new();
        let mut local: Vec<usize> = Vec::new();
        let mut dense: Vec<f64> = Vec::new();
        let slot = |local: &[usize], k: usize| local.iter().position(|&l| l == k);
        for c0 in (0..p.n).step_by(block.max(1)) {
            let c1 = (c0 + block).min(p.n);
            local.clear();
            for c in c0..c1 {
                for idx in p.colptr[c]..p.colptr[c + 1] {
                    for j in [p.rowval[idx], c] {
                        for &(k, _) in &self.terms[j] {
                            if slot(&local, k).is_none() {
                                local.push(k);
                            }
                        }
                    }
                }
            }
            let m = local.len();
            dense.clear();
            dense.resize(m * m, 0.0);
            for c in c0..c1 {
                for idx in p.colptr[c]..p.colptr[c + 1] {
                    let (r, v) = (p.rowval[idx], p.nzval[idx]);
                    // Full symmetric P: v at (r, c) and (c, r).
                    let pairs: &[(usize, usize)] =
                        if r == c { &[(r, c)] } else { &[(r, c), (c, r)] };
                    for &(a, b) in pairs {
                        for &(ka, wa) in &self.terms[a] {
                            let ia = slot(&local, ka).expect("collected above");
                            qz[ka] += v * wa * self.offset[b];
                            for &(kb, wb) in &self.terms[b] {
                                let ib = slot(&local, kb).expect("collected above");
                                dense[ia * m + ib] += v * wa * wb;
                            }
                        }
                    }
                }
            }
            for ia in 0..m {
                for ib in 0..m {
                    let (ka, kb) = (local[ia], local[ib]);
                    let val = dense[ia * m + ib];
                    if ka <= kb && val != 0.0 {
                        // (ka, kb) and (kb, ka) hold the same value: keep one.
                        trip.push((kb, ka, val));
                    }
                }
            }
        }
        (csc_from_triplets(self.n_free, self.n_free, trip), qz)
    }

    /// A row aᵀx ≤ b as a row in z: (aᵀN) z ≤ b − aᵀx₀.
    pub fn project_row(&self, row: &Row) -> Row {
        let mut entries: Vec<(usize, f64)> = Vec::with_capacity(row.entries.len() * 2);
        let mut rhs = row.rhs;
        for &(j, a) in &row.entries {
            rhs -= a * self.offset[j];
            for &(k, w) in &self.terms[j] {
                add_term(&mut entries, k, a * w);
            }
        }
        Row { entries, rhs }
    }
}

/// (column, row, value) triplets, duplicates summed, to CSC.
pub(crate) fn csc_from_triplets(
    m: usize,
    n: usize,
    mut trip: Vec<(usize, usize, f64)>,
) -> CscMatrix<f64> {
    trip.sort_unstable_by_key(|x| (x.0, x.1));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(trip.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(trip.len());
    let mut last: Option<(usize, usize)> = None;
    for &(j, i, v) in &trip {
        if last == Some((j, i)) {
            *nzval.last_mut().expect("a previous entry exists") += v;
            continue;
        }
        last = Some((j, i));
        colptr[j + 1] += 1;
        rowval.push(i);
        nzval.push(v);
    }
    for j in 0..n {
        colptr[j + 1] += colptr[j];
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(entries: &[(usize, f64)], rhs: f64) -> Row {
        Row {
            entries: entries.to_vec(),
            rhs,
        }
    }

    /// x0 + x1 = 2, x1 − x2 = 0 on 4 variables, in the order written: row 1
    /// pivots on x1 (x1 = 2 − x0), row 2 on x2 (= 2 − x0); x0, x3 stay free.
    #[test]
    fn eliminated_variables_meet_every_equality_and_the_cost_projects() {
        let eqs = [
            row(&[(0, 1.0), (1, 1.0)], 2.0),
            row(&[(1, 1.0), (2, -1.0)], 0.0),
        ];
        let e = Elimination::new(4, &eqs).unwrap();
        assert_eq!(e.n_free, 2);
        let x = e.expand(&[0.5, -1.0]);
        for r in &eqs {
            let v: f64 = r.entries.iter().map(|&(j, a)| a * x[j]).sum();
            assert!((v - r.rhs).abs() < 1e-15);
        }
        // P = diag(1, 2, 3, 4) (upper triangle), q = (1, 0, 0, 1): the
        // projected cost must equal the original one up to a constant.
        let p = CscMatrix::new(
            4,
            4,
            vec![0, 1, 2, 3, 4],
            vec![0, 1, 2, 3],
            vec![1.0, 2.0, 3.0, 4.0],
        );
        let q = [1.0, 0.0, 0.0, 1.0];
        let (pz, qz) = e.project_cost(&p, &q, 2);
        let full = |x: &[f64]| {
            0.5 * (0..4).map(|i| p.nzval[i] * x[i] * x[i]).sum::<f64>()
                + (0..4).map(|i| q[i] * x[i]).sum::<f64>()
        };
        let reduced = |z: &[f64]| {
            let mut v = 0.0;
            for c in 0..pz.n {
                for idx in pz.colptr[c]..pz.colptr[c + 1] {
                    let r = pz.rowval[idx];
                    let w = if r == c { 0.5 } else { 1.0 };
                    v += w * pz.nzval[idx] * z[r] * z[c];
                }
            }
            v + qz.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
        };
        let c0 = full(&e.expand(&[0.0, 0.0])) - reduced(&[0.0, 0.0]);
        for z in [[0.5, -1.0], [2.0, 3.0], [-0.7, 0.1]] {
            assert!((full(&e.expand(&z)) - reduced(&z) - c0).abs() < 1e-12);
        }
        // A row on an eliminated variable: x1 ≤ 1 becomes −x0 ≤ −1 in z.
        let r = e.project_row(&row(&[(1, 1.0)], 1.0));
        for z in [[0.5, -1.0], [2.0, 3.0]] {
            let x = e.expand(&z);
            let lhs: f64 = r.entries.iter().map(|&(k, a)| a * z[k]).sum();
            assert!((lhs - r.rhs - (x[1] - 1.0)).abs() < 1e-15);
        }
    }

    /// x0 = 1, then 2·x0 + x1 = 4 pins x1 = 2; x1 + x2 − x3 = 0 has two
    /// unknowns left and stays a row (x2 − x3 = −2 in z).
    #[test]
    fn pinned_points_are_solved_in_order_and_the_rest_is_kept() {
        let eqs = [
            row(&[(0, 1.0)], 1.0),
            row(&[(0, 2.0), (1, 1.0)], 4.0),
            row(&[(1, 1.0), (2, 1.0), (3, -1.0)], 0.0),
        ];
        let (e, kept) = Elimination::pinned(4, &eqs).unwrap();
        assert_eq!((e.n_free, kept), (2, vec![2]));
        let x = e.expand(&[0.5, 3.0]);
        assert_eq!(x, vec![1.0, 2.0, 0.5, 3.0]);
        let r = e.project_row(&eqs[2]);
        assert_eq!((r.entries, r.rhs), (vec![(0, 1.0), (1, -1.0)], -2.0));
        // A row with nothing left to pin: the full problem decides.
        let dependent = [row(&[(0, 1.0)], 1.0), row(&[(0, 2.0)], 2.0)];
        assert!(Elimination::pinned(2, &dependent).is_none());
    }

    #[test]
    fn dependent_or_contradictory_rows_are_left_to_the_full_problem() {
        let eqs = [row(&[(0, 1.0)], 1.0), row(&[(0, 2.0)], 3.0)];
        assert!(Elimination::new(2, &eqs).is_none());
    }
}
