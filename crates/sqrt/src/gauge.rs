//! Gauge-freedom diagnostics of a marginalization prior (seed 001 §5.2, eq. 27), always
//! evaluated in f64 whatever the run precision: the prior cost change for a perturbation Δ of
//! the linearization point and the smallest eigenvalue of `H_m`.

use crate::SqrtScalar;
use faer::{Mat, MatRef, Side};

/// `ΔE_m = ½‖r + JΔ‖² − ½‖r‖² = (JΔ)ᵀ(r + ½JΔ)` of a square-root prior, in f64.
pub fn cost_change_sqrt<S: SqrtScalar>(j: MatRef<'_, S>, r: &[S], delta: &[f64]) -> f64 {
    let mut e = 0.0;
    for i in 0..j.nrows() {
        let mut q = 0.0;
        for (c, d) in delta.iter().enumerate() {
            q += j[(i, c)].f64() * d;
        }
        e += q * (r[i].f64() + 0.5 * q);
    }
    e
}

/// `ΔE_m = ½ΔᵀHΔ + Δᵀb` of a Hessian prior (seed 001 eq. 27), in f64.
pub fn cost_change_hessian<S: SqrtScalar>(
    h: MatRef<'_, S>,
    b: MatRef<'_, S>,
    delta: &[f64],
) -> f64 {
    let n = h.nrows();
    let mut e = 0.0;
    for r in 0..n {
        let mut hd = 0.0;
        for (c, d) in delta.iter().enumerate() {
            hd += h[(r, c)].f64() * d;
        }
        e += delta[r] * (0.5 * hd + b[(r, 0)].f64());
    }
    e
}

/// Eigenvalues, ascending, of a symmetric matrix (lower triangle read) copied to f64; `None`
/// if the eigen solver fails.
fn symmetric_eigenvalues<S: SqrtScalar>(h: MatRef<'_, S>) -> Option<Vec<f64>> {
    let n = h.nrows();
    let a = Mat::<f64>::from_fn(n, n, |r, c| {
        if r >= c {
            h[(r, c)].f64()
        } else {
            h[(c, r)].f64()
        }
    });
    a.self_adjoint_eigenvalues(Side::Lower).ok()
}

/// `j` copied to f64.
fn to_f64<S: SqrtScalar>(j: MatRef<'_, S>) -> Mat<f64> {
    Mat::from_fn(j.nrows(), j.ncols(), |r, c| j[(r, c)].f64())
}

/// `min / max` of `v`; NaN when `v` is empty or its largest value is not positive.
fn min_over_max(v: &[f64]) -> f64 {
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if hi > 0.0 { lo / hi } else { f64::NAN }
}

/// Smallest eigenvalue of a symmetric matrix (lower triangle read), in f64; NaN if the
/// eigen solver fails or the matrix is empty.
pub fn min_eigenvalue<S: SqrtScalar>(h: MatRef<'_, S>) -> f64 {
    symmetric_eigenvalues(h)
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// `λ_min / λ_max` of a symmetric matrix (lower triangle read), in f64: negative when it is
/// indefinite, about ±1e-15 when singular (the eigen solver's own error), NaN when the solver
/// fails, the matrix is empty or zero.
pub fn relative_min_eigenvalue<S: SqrtScalar>(h: MatRef<'_, S>) -> f64 {
    symmetric_eigenvalues(h).map_or(f64::NAN, |v| min_over_max(&v))
}

/// `(σ_min / σ_max)²` of a square-root factor `J` over its `min(rows, cols)` singular values:
/// `λ_min / λ_max` of `JᵀJ` on the row space of `J` (all of it when `J` has full column rank),
/// without forming `JᵀJ`, so without squaring the rounding error; in f64. Never negative, 0 when
/// `J` lost rank; NaN when the SVD fails or `J` is empty or zero.
pub fn relative_min_eigenvalue_jtj<S: SqrtScalar>(j: MatRef<'_, S>) -> f64 {
    let j64 = to_f64(j);
    j64.singular_values()
        .map_or(f64::NAN, |v| min_over_max(&v).powi(2))
}

/// [`min_eigenvalue`] and [`relative_min_eigenvalue`] from one eigendecomposition.
pub fn min_and_relative_eigenvalue<S: SqrtScalar>(h: MatRef<'_, S>) -> (f64, f64) {
    match symmetric_eigenvalues(h) {
        Some(v) if !v.is_empty() => (v[0], min_over_max(&v)),
        _ => (f64::NAN, f64::NAN),
    }
}

/// Both figures of a square-root prior from one SVD of `J` (in f64): the smallest eigenvalue
/// of `JᵀJ`, `σ_min²` (0 when `J` has fewer rows than columns: `JᵀJ` is singular), and
/// [`relative_min_eigenvalue_jtj`]. More accurate than [`min_eigenvalue_jtj`], whose product
/// squares the rounding error, and half the work of calling both. NaNs when the SVD fails.
pub fn jtj_min_and_relative_eigenvalue<S: SqrtScalar>(j: MatRef<'_, S>) -> (f64, f64) {
    let j64 = to_f64(j);
    match j64.singular_values() {
        Ok(v) if !v.is_empty() => {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let min = if j.nrows() >= j.ncols() { lo * lo } else { 0.0 };
            (min, min_over_max(&v).powi(2))
        }
        _ => (f64::NAN, f64::NAN),
    }
}

/// Smallest eigenvalue of `JᵀJ` with the product formed in f64.
pub fn min_eigenvalue_jtj<S: SqrtScalar>(j: MatRef<'_, S>) -> f64 {
    let j64 = to_f64(j);
    let h = j64.transpose() * &j64;
    min_eigenvalue(h.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::smoother_testutil::{gauss, rng};

    /// A seeded `m × n` matrix of standard normal entries.
    fn random<S: SqrtScalar>(m: usize, n: usize, seed: u64) -> Mat<S> {
        let mut r = rng(seed);
        Mat::from_fn(m, n, |_, _| S::c(gauss(&mut r)))
    }

    fn check<S: SqrtScalar>(tol: f64) {
        // tall: full column rank, σ_min² is λ_min of JᵀJ
        let j = random::<S>(40, 30, 7);
        let (min, rel) = jtj_min_and_relative_eigenvalue(j.as_ref());
        let (min_ref, rel_ref) = (
            min_eigenvalue_jtj(j.as_ref()),
            relative_min_eigenvalue_jtj(j.as_ref()),
        );
        assert!(
            min > 0.0 && (min - min_ref).abs() <= tol * min_ref,
            "{min} {min_ref}"
        );
        assert!((rel - rel_ref).abs() <= 1e-12 * rel_ref, "{rel} {rel_ref}");
        // wide: JᵀJ is singular, its smallest eigenvalue 0 (the product's is rounding noise)
        let w = random::<S>(20, 30, 9);
        let (min, rel) = jtj_min_and_relative_eigenvalue(w.as_ref());
        let lmax = w.singular_values().unwrap()[0].f64().powi(2);
        assert_eq!(min, 0.0);
        assert!(min_eigenvalue_jtj(w.as_ref()).abs() < 1e-12 * lmax);
        assert!(rel > 0.0 && rel < 1.0);
        // the Hessian form: one decomposition gives both
        let h = j.transpose() * &j;
        let (min, rel) = min_and_relative_eigenvalue(h.as_ref());
        assert_eq!(min, min_eigenvalue(h.as_ref()));
        assert_eq!(rel, relative_min_eigenvalue(h.as_ref()));
    }

    #[test]
    fn one_decomposition_gives_both_prior_figures_f64() {
        check::<f64>(1e-9);
    }

    #[test]
    fn one_decomposition_gives_both_prior_figures_f32() {
        // J's entries are f32, both routes work in f64: they agree as f64 would
        check::<f32>(1e-9);
    }
}
