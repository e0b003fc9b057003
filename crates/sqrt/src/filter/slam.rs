//! SLAM feature initialization into the square-root covariance (seed 000 eqs. 24–27).

use super::qr::pqr_apply;
use super::update::touched_cols;
use super::{FilterError, abs, one, sqrt, zero};
use crate::SqrtScalar;
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::linalg::{temp_mat_scratch, temp_mat_zeroed};
use faer::mat::AsMatMut;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Col, ColRef, Mat, MatRef, Par};
use faer::{ColMut, MatMut};

/// Result of [`slam_initialize`].
pub struct SlamInit<S: SqrtScalar> {
    /// Augmented upper-triangular square root `U′` ((n + p) × (n + p)), feature last (eq. 27).
    pub u: Mat<S>,
    /// Correction of the feature estimate: `f̂ ← f̂ + df` (`df = H′_{f2}⁻¹ r₂`).
    pub df: Col<S>,
    /// Nullspace rows `H′_x` ((m − p) × n) of eq. 26, for the ordinary update (whitened).
    pub h_null: Mat<S>,
    /// Nullspace residual `r₁` (m − p).
    pub r_null: Col<S>,
}

/// Initializes a new feature (p states, appended last) from whitened `r = H_x δx + H_f δf + n`
/// (`H_x` m × n over the current state, `H_f` m × p, m > p): P-QR of `H_f` co-rotating `[H_x | r]`
/// (eqs. 24–26), then `U′ = [[U, −U H′_{x2}ᵀ H′_{f2}^{-ᵀ}], [0, H′_{f2}^{-ᵀ}]]` (eq. 27 with the sign
/// of sqrtVINS and `R′ = I`), upper triangular without QR because `H′_{f2}` is lower triangular.
pub fn slam_initialize<S: SqrtScalar>(
    u: MatRef<'_, S>,
    hx: MatRef<'_, S>,
    hf: MatRef<'_, S>,
    r: ColRef<'_, S>,
) -> Result<SlamInit<S>, FilterError> {
    let n = u.nrows();
    let (m, p) = hf.shape();
    assert!(hx.shape() == (m, n) && r.nrows() == m && m > p && u.ncols() == n);
    let e = Mat::<S>::from_fn(m, n + 1, |i, j| if j < n { hx[(i, j)] } else { r[i] });
    let (f, qe, _) = pqr_apply(hf, e.as_ref());
    check_feature_factor(f.as_ref())?;
    let hx2 = qe.submatrix(m - p, 0, p, n);
    let r2 = qe.col(n).subrows(m - p, p);
    // H'_f2^{-ᵀ} (upper) by solving H'_f2ᵀ X = I
    let mut fit = Mat::<S>::from_fn(p, p, |i, j| if i == j { one() } else { zero() });
    solve_upper_triangular_in_place(f.transpose(), fit.as_mut(), Par::Seq);
    // Y = U H'_x2ᵀ over the touched leading k states (eq. 28 structure)
    let k = touched_cols(hx2);
    let mut y = Mat::<S>::zeros(n, p);
    tri_matmul(
        y.as_mut().subrows_mut(0, k),
        BlockStructure::Rectangular,
        Accum::Replace,
        u.submatrix(0, 0, k, k),
        BlockStructure::TriangularUpper,
        hx2.subcols(0, k).transpose(),
        BlockStructure::Rectangular,
        one::<S>(),
        Par::Seq,
    );
    let mut up = Mat::<S>::zeros(n + p, n + p);
    up.as_mut()
        .submatrix_mut(0, 0, n, n)
        .copy_from_triangular_upper(u);
    faer::linalg::matmul::matmul(
        up.as_mut().submatrix_mut(0, n, n, p),
        Accum::Replace,
        y.as_ref(),
        fit.as_ref(),
        S::c(-1.0),
        Par::Seq,
    );
    up.as_mut()
        .submatrix_mut(n, n, p, p)
        .copy_from_triangular_upper(fit.as_ref());
    let mut df = r2.to_owned();
    solve_lower_triangular_in_place(f.as_ref(), df.as_mat_mut(), Par::Seq);
    if !df.iter().all(|v| v.finite()) {
        return Err(FilterError::NotFinite {
            what: "feature correction",
        });
    }
    Ok(SlamInit {
        u: up,
        df,
        h_null: qe.submatrix(0, 0, m - p, n).to_owned(),
        r_null: qe.col(n).subrows(0, m - p).to_owned(),
    })
}

/// Workspace of [`slam_initialize_in_place`] for `n` states, `m` rows and `p` feature states.
pub fn slam_initialize_scratch<S: SqrtScalar>(n: usize, m: usize, p: usize) -> StackReq {
    StackReq::all_of(&[
        StackReq::new::<S>(m),
        temp_mat_scratch::<S>(n, p),
        temp_mat_scratch::<S>(p, p),
    ])
}

/// [`slam_initialize`] in place, allocating nothing once `u` has the capacity of `n + p`
/// columns: `u` (n × n upper) becomes `U′` ((n + p) × (n + p)), `df` gets the feature
/// correction, and rows `0..m − p` of `hx` and `r` are left holding the nullspace rows of
/// eq. 26 (over the same `n` columns) for the ordinary update. The QR of `H_f` is a QL by `p`
/// Householder reflections from the last column (the lower-triangular `F` comes out in the last
/// `p` rows, which is what Lemma 1's permutation achieves), co-rotating only the nonzero
/// columns of `hx`; `hf` is overwritten.
pub fn slam_initialize_in_place<S: SqrtScalar>(
    u: &mut Mat<S>,
    mut hx: MatMut<'_, S>,
    mut hf: MatMut<'_, S>,
    mut r: ColMut<'_, S>,
    mut df: ColMut<'_, S>,
    stack: &mut MemStack,
) -> Result<(), FilterError> {
    let n = u.nrows();
    let (m, p) = hf.shape();
    assert!(
        hx.nrows() == m && hx.ncols() == n && r.nrows() == m && df.nrows() == p && m > p,
        "slam_initialize_in_place: shapes"
    );
    let (mut v, stack) = stack.make_with(m, |_| zero::<S>());
    for j in (0..p).rev() {
        // reflector on rows 0..len of column j, leaving its mass in row len − 1
        let len = m - p + j + 1;
        let mut nrm = zero::<S>();
        for i in 0..len {
            nrm += hf[(i, j)] * hf[(i, j)];
        }
        let nrm = sqrt(nrm);
        if nrm == zero::<S>() {
            continue;
        }
        let last = hf[(len - 1, j)];
        let alpha = if last > zero::<S>() { -nrm } else { nrm };
        for i in 0..len {
            v[i] = hf[(i, j)];
        }
        v[len - 1] -= alpha;
        let vv = v[..len].iter().fold(zero::<S>(), |a, &x| a + x * x);
        if vv == zero::<S>() {
            continue;
        }
        let beta = S::c(2.0) / vv;
        let reflect = |x: &mut [S]| {
            let mut s = zero::<S>();
            for (&vt, &xt) in v[..len].iter().zip(x.iter()) {
                s += vt * xt;
            }
            if s != zero::<S>() {
                let s = s * beta;
                for (xt, &vt) in x.iter_mut().zip(v[..len].iter()) {
                    *xt -= s * vt;
                }
            }
        };
        for c in 0..=j {
            reflect(&mut col_mut_slice(hf.rb_mut(), c)[..len]);
        }
        for c in 0..n {
            reflect(&mut col_mut_slice(hx.rb_mut(), c)[..len]);
        }
        reflect(
            &mut r
                .rb_mut()
                .try_as_col_major_mut()
                .expect("contiguous")
                .as_slice_mut()[..len],
        );
    }
    let f = hf.rb().subrows(m - p, p);
    check_feature_factor(f)?;
    // df = F⁻¹ r₂
    df.copy_from(r.rb().subrows(m - p, p));
    solve_lower_triangular_in_place(f, df.rb_mut().as_mat_mut(), Par::Seq);
    if !df.iter().all(|x| x.finite()) {
        return Err(FilterError::NotFinite {
            what: "feature correction",
        });
    }
    // F^{-ᵀ} (upper) by solving Fᵀ X = I
    let (mut fit, stack) = temp_mat_zeroed::<S, _, _>(p, p, stack);
    let mut fit = fit.as_mat_mut();
    for i in 0..p {
        fit[(i, i)] = one();
    }
    solve_upper_triangular_in_place(f.transpose(), fit.rb_mut(), Par::Seq);
    // Y = U H′_x2ᵀ over the touched leading k states (eq. 28 structure)
    let hx2 = hx.rb().subrows(m - p, p);
    let k = touched_cols(hx2);
    let (mut y, _) = temp_mat_zeroed::<S, _, _>(n, p, stack);
    let mut y = y.as_mat_mut();
    tri_matmul(
        y.rb_mut().subrows_mut(0, k),
        BlockStructure::Rectangular,
        Accum::Replace,
        u.as_ref().submatrix(0, 0, k, k),
        BlockStructure::TriangularUpper,
        hx2.subcols(0, k).transpose(),
        BlockStructure::Rectangular,
        one::<S>(),
        Par::Seq,
    );
    u.resize_with(n + p, n + p, |_, _| zero::<S>());
    faer::linalg::matmul::matmul(
        u.as_mut().submatrix_mut(0, n, n, p),
        Accum::Replace,
        y.rb(),
        fit.rb(),
        S::c(-1.0),
        Par::Seq,
    );
    let mut corner = u.as_mut().submatrix_mut(n, n, p, p);
    for j in 0..p {
        for i in 0..p {
            corner[(i, j)] = if i <= j { fit[(i, j)] } else { zero() };
        }
    }
    Ok(())
}

/// Numerical invertibility of the feature's triangular factor `F` (p × p): finite, and the
/// smallest |diagonal| above `1e3·ε` of the largest.
fn check_feature_factor<S: SqrtScalar>(f: MatRef<'_, S>) -> Result<(), FilterError> {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for i in 0..f.nrows() {
        let d = abs(f[(i, i)]).f64();
        lo = lo.min(d);
        hi = hi.max(d);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(FilterError::NotFinite {
            what: "feature Jacobian",
        });
    }
    if lo <= hi * 1e3 * S::EPSILON.f64() || lo == 0.0 {
        return Err(FilterError::SingularFeatureJacobian { min_abs_diag: lo });
    }
    Ok(())
}

fn col_mut_slice<'a, S: SqrtScalar>(a: MatMut<'a, S>, c: usize) -> &'a mut [S] {
    a.col_mut(c)
        .try_as_col_major_mut()
        .expect("column-major")
        .as_slice_mut()
}
