//! Flat-QR marginalization into a square-root prior (seed 001 §4.2–4.3).
//!
//! The input is a stacked `[J | r]` (col-major, `J` with the marginalized columns **first**).
//! [`flat_qr_in_place`] is a pivot-free Householder QR that is rank revealing: when the
//! remaining norm of a column is at or below the rank threshold no reflector is applied, the
//! column's remaining entries are zeroed and the **row does not advance** (seed 001 Fig. 3,
//! right). The result is "flat": `rank` non-zero rows, every step one row high. Panels are
//! factored by the recursive panel QR shared with the filter (`crate::householder`) and applied
//! to the trailing columns as one compact-WY block (faer's kernel), so the bulk of the work is
//! GEMM.
//!
//! [`flat_qr_marginalize_into`] (allocation-free into a reused [`SqrtPrior`]) and
//! [`flat_qr_marginalize`] keep rows `marg_rank..rank` of the kept columns: `J_m = R̃`,
//! `r_m = r̃` with `R̃ᵀR̃ = H̃` and `R̃ᵀr̃ = b̃`, the (pseudo-)Schur complement (seed 001 eqs.
//! 19, 20, 22–25).

use crate::SqrtScalar;
use crate::householder::{norm, panel_qr};
use crate::util::{sqrt, zero};
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::householder::{
    apply_block_householder_transpose_on_the_left_in_place_scratch,
    apply_block_householder_transpose_on_the_left_in_place_with_conj,
};
use faer::mat::AsMatMut;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Conj, Mat, MatMut, MatRef, Par};

/// Panel width of the blocked flat QR (columns whose reflectors are applied as one block); 16
/// measured best against 8, 24 and 32 at 150×60–600×100 (f32 and f64).
pub const FLAT_QR_BLOCK: usize = 16;

/// When a column counts as linearly dependent on the previous ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RankThreshold {
    /// Remaining norm ≤ `t` (Basalt: `t = √eps`, which depends on the units of `J`).
    Absolute(f64),
    /// Remaining norm ≤ `t · ‖column‖` (original column norm): invariant to the scaling of
    /// each parameter and of the whole system; a column is dependent if its angle to the span
    /// of the previous ones is below about `t` radians.
    Relative(f64),
}

impl RankThreshold {
    /// The default, `Relative(√eps)` of the precision `S` (f32 3.5e-4, f64 1.5e-8): the same
    /// numbers as Basalt's absolute threshold but scale-free, so a weak yet genuine prior (e.g. a
    /// 1e-4 yaw weight in f32) is not discarded just because of its units.
    pub fn default_for<S: SqrtScalar>() -> Self {
        RankThreshold::Relative(S::EPSILON.f64().sqrt())
    }
}

/// Ranks revealed by the flat QR.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlatQrInfo {
    /// rank of `J` (number of non-zero rows of R).
    pub rank: usize,
    /// rank of the marginalized columns `J_μ` (rows of R they occupy).
    pub marg_rank: usize,
}

/// Scratch of [`flat_qr_in_place`] for an `m × (n+1)` stacked `[J | r]`.
pub fn flat_qr_scratch<S: SqrtScalar>(m: usize, n_plus_r: usize) -> StackReq {
    let nb = FLAT_QR_BLOCK;
    StackReq::all_of(&[
        StackReq::new::<S>(n_plus_r),
        faer::linalg::temp_mat_scratch::<S>(nb, nb),
        apply_block_householder_transpose_on_the_left_in_place_scratch::<S>(m, nb, n_plus_r),
    ])
}

/// Flat (rank-revealing, pivot-free) Householder QR of the stacked `a = [J | r]` in place; the
/// last column is the residual and is only transformed. `n_marg` leading columns are the
/// marginalized ones. On return `a` holds `[R | Qᵀr]` with exact zeros below the flat profile.
///
/// Panels of up to [`FLAT_QR_BLOCK`] columns starting at the current row are factored by the
/// shared recursive panel QR, which stops at the first dependent column; the panel's reflectors
/// reach all later columns as one block product, the dependent column's remainder is zeroed and
/// the next panel starts right after it on the same row.
pub fn flat_qr_in_place<S: SqrtScalar>(
    mut a: MatMut<'_, S>,
    n_marg: usize,
    tol: RankThreshold,
    par: Par,
    stack: &mut MemStack,
) -> FlatQrInfo {
    let m = a.nrows();
    let n = a.ncols().saturating_sub(1);
    let n_marg = n_marg.min(n);
    let (mut thresh, stack) = stack.make_with::<S>(n.max(1), |_| zero());
    for c in 0..n {
        thresh[c] = match tol {
            RankThreshold::Absolute(t) => S::c(t),
            RankThreshold::Relative(t) => S::c(t) * col_norm(a.rb(), c, 0),
        };
    }
    let nb = FLAT_QR_BLOCK.min(m.min(n)).max(1);
    let (mut h, stack) = faer::linalg::temp_mat_zeroed::<S, _, _>(nb, nb, stack);
    let mut h = h.as_mat_mut();
    let (mut row, mut col, mut marg_rank) = (0usize, 0usize, 0usize);
    while col < n && row < m {
        let b = nb.min(n - col).min(m - row);
        let (mut panel, trail) = a.rb_mut().get_mut(row.., col..).split_at_col_mut(b);
        let mut hh = h.rb_mut().get_mut(..b, ..b);
        let k = panel_qr(
            panel.rb_mut(),
            hh.rb_mut(),
            Some(&thresh[col..col + b]),
            par,
            stack,
        );
        if k > 0 {
            apply_block_householder_transpose_on_the_left_in_place_with_conj(
                panel.rb().get(.., ..k),
                hh.rb().get(..k, ..k),
                Conj::Yes,
                trail,
                par,
                stack,
            );
        }
        // exact zeros below R; a dependent column (k < b) loses its remainder (no reflector)
        let done = if k < b { k + 1 } else { b };
        for jj in 0..k {
            panel.rb_mut().col_mut(jj).get_mut(jj + 1..).fill(zero());
        }
        if k < b {
            panel.rb_mut().col_mut(k).get_mut(k..).fill(zero());
        }
        if n_marg > col && n_marg <= col + done {
            marg_rank = row + (n_marg - col).min(k);
        }
        row += k;
        col += done;
    }
    if col < n_marg {
        marg_rank = row;
    }
    FlatQrInfo {
        rank: row,
        marg_rank,
    }
}

/// Euclidean norm of `a[row.., c]`.
fn col_norm<S: SqrtScalar>(a: MatRef<'_, S>, c: usize, row: usize) -> S {
    let col = a.col(c).get(row..);
    match col.try_as_col_major() {
        Some(x) => norm(x.as_slice()),
        None => {
            let mut s = zero::<S>();
            for i in 0..col.nrows() {
                s += col[i] * col[i];
            }
            sqrt(s)
        }
    }
}

/// A marginalization prior in square-root form `E_m = ½‖r + J(x ⊟ x⁰)‖²` (seed 001 eq. 4).
#[derive(Clone, Debug)]
pub struct SqrtPrior<S: SqrtScalar> {
    /// `rank × n_kept` Jacobian.
    pub j: Mat<S>,
    /// residual, `rank` entries.
    pub r: Vec<S>,
}

impl<S: SqrtScalar> SqrtPrior<S> {
    /// Number of rows (the rank of the prior).
    pub fn rank(&self) -> usize {
        self.j.nrows()
    }
    /// Number of parameters it constrains.
    pub fn n_cols(&self) -> usize {
        self.j.ncols()
    }
    /// Shifts the expansion point by `δ`: `r ← r + J δ` (seed 001 §3.1.3), `J` unchanged.
    pub fn shift(&mut self, delta: &[S]) {
        shift_prior(self.j.as_ref(), &mut self.r, delta);
    }
}

/// `r ← r + J δ` (seed 001 §3.1.3: moving the linearization point of a square-root prior).
pub fn shift_prior<S: SqrtScalar>(j: MatRef<'_, S>, r: &mut [S], delta: &[S]) {
    debug_assert_eq!(j.ncols(), delta.len());
    for (c, &d) in delta.iter().enumerate() {
        let col = j.col(c);
        for (i, ri) in r.iter_mut().enumerate() {
            *ri += col[i] * d;
        }
    }
}

/// Scratch of [`flat_qr_marginalize`] / [`flat_qr_marginalize_into`] for an `m × (n+1)`
/// stacked `[J | r]`.
pub fn flat_qr_marginalize_scratch<S: SqrtScalar>(m: usize, n_plus_r: usize) -> StackReq {
    flat_qr_scratch::<S>(m, n_plus_r)
}

/// Marginalizes the first `n_marg` columns of the stacked `a = [J | r]` (destroyed) into
/// `prior`: flat QR, then rows `marg_rank..rank` of the kept columns become `J_m = R̃`,
/// `r_m = r̃` (seed 001 §4.2, eqs. 19–20; rank-deficient: eqs. 24–25). Rows below `rank` only
/// carry a constant cost and are dropped. `prior`'s buffers are resized in place, so nothing
/// is allocated once they have held a prior of this size (`rank − marg_rank` rows × `n − n_marg`
/// columns) or larger.
pub fn flat_qr_marginalize_into<S: SqrtScalar>(
    mut a: MatMut<'_, S>,
    n_marg: usize,
    tol: RankThreshold,
    par: Par,
    stack: &mut MemStack,
    prior: &mut SqrtPrior<S>,
) -> FlatQrInfo {
    let info = flat_qr_in_place(a.rb_mut(), n_marg, tol, par, stack);
    let n = a.ncols() - 1;
    let n_marg = n_marg.min(n);
    let (rows, cols) = (info.rank - info.marg_rank, n - n_marg);
    crate::util::reserve_with_headroom(&mut prior.j, rows, cols);
    prior.j.resize_with(rows, cols, |_, _| zero());
    prior
        .j
        .copy_from(a.rb().get(info.marg_rank..info.rank, n_marg..n));
    prior.r.clear();
    crate::util::reserve_vec_with_headroom(&mut prior.r, rows, 0);
    prior
        .r
        .extend(a.rb().col(n).get(info.marg_rank..info.rank).iter().copied());
    info
}

/// [`flat_qr_marginalize_into`] into a new prior (allocates; for tests and one-off use).
pub fn flat_qr_marginalize<S: SqrtScalar>(
    a: MatMut<'_, S>,
    n_marg: usize,
    tol: RankThreshold,
    par: Par,
    stack: &mut MemStack,
) -> (SqrtPrior<S>, FlatQrInfo) {
    let mut prior = SqrtPrior {
        j: Mat::zeros(0, 0),
        r: Vec::new(),
    };
    let info = flat_qr_marginalize_into(a, n_marg, tol, par, stack, &mut prior);
    (prior, info)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gauge;
    use crate::schur::{HessianPrior, ldlt_sqrt};
    use crate::smoother_testutil::{from_na, gauss, pinv_sym, pseudo_schur, rel, rng};
    use faer::dyn_stack::MemBuffer;
    use nalgebra::DMatrix;

    /// Random m×(n+1) stacked [J | r]; `dup` lists (dst, src) column copies, `comb` (dst, a, b)
    /// makes column dst = 0.5·a + b, both creating exact rank deficiencies.
    fn stacked(
        seed: u64,
        m: usize,
        n: usize,
        dup: &[(usize, usize)],
        comb: &[(usize, usize, usize)],
    ) -> DMatrix<f64> {
        let mut r = rng(seed);
        let mut a = DMatrix::from_fn(m, n + 1, |_, _| gauss(&mut r));
        // a column scale spread of 1e3 makes the problem mildly ill-conditioned
        for c in 0..n {
            let s = 10f64.powf(3.0 * c as f64 / n as f64 - 1.5);
            for i in 0..m {
                a[(i, c)] *= s;
            }
        }
        for &(d, s) in dup {
            let col = a.column(s).into_owned();
            a.set_column(d, &col);
        }
        for &(d, x, y) in comb {
            let col = a.column(x) * 0.5 + a.column(y);
            a.set_column(d, &col);
        }
        a
    }

    fn flat_marg<S: SqrtScalar>(a: &DMatrix<f64>, nm: usize) -> (SqrtPrior<S>, FlatQrInfo) {
        let mut m = Mat::<S>::from_fn(a.nrows(), a.ncols(), |i, j| S::c(a[(i, j)]));
        let mut buf = MemBuffer::new(flat_qr_marginalize_scratch::<S>(a.nrows(), a.ncols()));
        flat_qr_marginalize(
            m.as_mut(),
            nm,
            RankThreshold::default_for::<S>(),
            Par::Seq,
            MemStack::new(&mut buf),
        )
    }

    fn prior_hb<S: SqrtScalar>(p: &SqrtPrior<S>) -> (DMatrix<f64>, DMatrix<f64>) {
        let j = DMatrix::from_fn(p.rank(), p.n_cols(), |i, c| p.j[(i, c)].f64());
        let r = DMatrix::from_fn(p.rank(), 1, |i, _| p.r[i].f64());
        (j.transpose() * &j, j.transpose() * r)
    }

    fn check_equals_pseudo_schur<S: SqrtScalar>(
        a: &DMatrix<f64>,
        nm: usize,
        tol: f64,
        rank: usize,
        marg_rank: usize,
    ) {
        let n = a.ncols() - 1;
        let (p, info) = flat_marg::<S>(a, nm);
        assert_eq!(info, FlatQrInfo { rank, marg_rank }, "{}", S::NAME);
        assert_eq!(p.rank(), rank - marg_rank);
        let jj = a.columns(0, n).into_owned();
        let rr = a.columns(n, 1).into_owned();
        let (ht, bt) = pseudo_schur(&jj, &rr, nm, 1e-9);
        let (h, b) = prior_hb(&p);
        let eh = rel(from_na(&h).as_ref(), from_na(&ht).as_ref());
        let eb = rel(from_na(&b).as_ref(), from_na(&bt).as_ref());
        assert!(eh < tol && eb < tol, "{}: H {eh:e} b {eb:e}", S::NAME);
        // the flat R is semi-triangular: row i of the prior starts no earlier than row i-1
        for i in 1..p.rank() {
            let first = |row: usize| {
                (0..p.n_cols())
                    .find(|&c| p.j[(row, c)] != S::c(0.0))
                    .unwrap_or(usize::MAX)
            };
            assert!(first(i) > first(i - 1));
        }
    }

    #[test]
    fn flat_qr_full_rank_equals_schur() {
        // m > n and m < n (fewer rows than columns: rank = m)
        let a = stacked(1, 60, 40, &[], &[]);
        check_equals_pseudo_schur::<f64>(&a, 15, 1e-10, 40, 15);
        check_equals_pseudo_schur::<f32>(&a, 15, 2e-4, 40, 15);
        let a = stacked(2, 30, 40, &[], &[]);
        check_equals_pseudo_schur::<f64>(&a, 10, 1e-10, 30, 10);
    }

    #[test]
    fn flat_qr_rank_deficient_equals_pseudo_schur() {
        // J_μ (first 8 columns) has rank 6; one more dependency among the kept columns
        let a = stacked(3, 70, 36, &[(4, 1), (30, 20)], &[(2, 0, 3)]);
        check_equals_pseudo_schur::<f64>(&a, 8, 1e-9, 33, 6);
        check_equals_pseudo_schur::<f32>(&a, 8, 1e-3, 33, 6);
        // a dependency crossing μ and κ (κ column = a μ column) still reads off the rank
        let a = stacked(4, 50, 20, &[(12, 3)], &[]);
        check_equals_pseudo_schur::<f64>(&a, 6, 1e-9, 19, 6);
    }

    /// A row-major input (non-unit row stride) takes the generic in-panel path, same prior.
    #[test]
    fn row_major_input_takes_the_generic_path() {
        let a = stacked(10, 70, 36, &[(4, 1)], &[]);
        let (p, info) = flat_marg::<f64>(&a, 8);
        let mut t = Mat::<f64>::from_fn(a.ncols(), a.nrows(), |j, i| a[(i, j)]);
        let mut buf = MemBuffer::new(flat_qr_marginalize_scratch::<f64>(a.nrows(), a.ncols()));
        let (q, info_q) = flat_qr_marginalize(
            t.as_mut().transpose_mut(),
            8,
            RankThreshold::default_for::<f64>(),
            Par::Seq,
            MemStack::new(&mut buf),
        );
        assert_eq!(info, info_q);
        let ((hp, bp), (hq, bq)) = (prior_hb(&p), prior_hb(&q));
        assert!(rel(from_na(&hq).as_ref(), from_na(&hp).as_ref()) < 1e-12);
        assert!(rel(from_na(&bq).as_ref(), from_na(&bp).as_ref()) < 1e-12);
    }

    /// seed 001 §4.3.3: with (26) holding, the minimum-norm solution of the full system equals
    /// the minimum-norm solution of the reduced (prior) system, and back-substitution (33)
    /// recovers the μ part.
    #[test]
    fn minimum_norm_property() {
        let (nm, n) = (7, 25);
        let a = stacked(5, 60, n, &[(3, 1), (20, 15)], &[]);
        let j = a.columns(0, n).into_owned();
        let r = a.column(n).into_owned();
        let x_tot = -(j.clone().pseudo_inverse(1e-10).unwrap() * &r);
        let (p, info) = flat_marg::<f64>(&a, nm);
        assert_eq!((info.rank, info.marg_rank), (23, 6));
        let jm = DMatrix::from_fn(p.rank(), p.n_cols(), |i, c| p.j[(i, c)]);
        let rm = DMatrix::from_fn(p.rank(), 1, |i, _| p.r[i]);
        let x_red = -(jm.pseudo_inverse(1e-10).unwrap() * rm);
        let e = (x_red.column(0) - x_tot.rows(nm, n - nm)).norm() / x_tot.norm();
        assert!(e < 1e-9, "κ part {e:e}");
        let h = j.transpose() * &j;
        let b = j.transpose() * &r;
        let hmm = h.view((0, 0), (nm, nm)).into_owned();
        let hmk = h.view((0, nm), (nm, n - nm)).into_owned();
        let x_mu = -(pinv_sym(&hmm, 1e-12) * (b.rows(0, nm) + hmk * x_red.column(0)));
        let e = (x_mu - x_tot.rows(0, nm)).norm() / x_tot.norm();
        assert!(e < 1e-8, "μ part {e:e}");
    }

    #[test]
    fn shift_moves_the_expansion_point() {
        let a = stacked(6, 40, 12, &[], &[]);
        let (p, _) = flat_marg::<f64>(&a, 4);
        let mut r = rng(7);
        let s: Vec<f64> = (0..p.n_cols()).map(|_| gauss(&mut r)).collect();
        let d: Vec<f64> = (0..p.n_cols()).map(|_| gauss(&mut r)).collect();
        let mut q = p.clone();
        q.shift(&s);
        // E_q(d − s) = E_p(d)
        let dm: Vec<f64> = d.iter().zip(&s).map(|(x, y)| x - y).collect();
        let ep = 0.5 * p.r.iter().map(|x| x * x).sum::<f64>()
            + gauge::cost_change_sqrt(p.j.as_ref(), &p.r, &d);
        let eq = 0.5 * q.r.iter().map(|x| x * x).sum::<f64>()
            + gauge::cost_change_sqrt(q.j.as_ref(), &q.r, &dm);
        assert!((ep - eq).abs() < 1e-10 * ep);
        // the Hessian form shifts the same way (seed 001 eq. 6)
        let (h, b) = prior_hb(&p);
        let mut hp = HessianPrior {
            h: from_na(&h),
            b: from_na(&b),
        };
        let e0 = gauge::cost_change_hessian(hp.h.as_ref(), hp.b.as_ref(), &d);
        hp.shift(&s);
        let e1 = gauge::cost_change_hessian(hp.h.as_ref(), hp.b.as_ref(), &dm)
            - gauge::cost_change_hessian(
                hp.h.as_ref(),
                hp.b.as_ref(),
                &s.iter().map(|x| -x).collect::<Vec<_>>(),
            );
        assert!((e0 - e1).abs() < 1e-9 * e0.abs().max(1.0), "{e0} {e1}");
    }

    /// SC baseline with LDLT square root reproduces the flat-QR prior's Hessian, and reads off
    /// the rank of a PSD rank-deficient Schur complement.
    #[test]
    fn schur_and_ldlt_sqrt_baselines() {
        let a = stacked(8, 60, 30, &[(20, 12)], &[(2, 0, 1)]);
        let af = Mat::<f64>::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)]);
        let (hp, rank_mu) = HessianPrior::marginalize_stacked(af.as_ref(), 8, 1e-10, Par::Seq);
        assert_eq!(rank_mu, 7);
        let (ht, bt) = pseudo_schur(
            &a.columns(0, 30).into_owned(),
            &a.columns(30, 1).into_owned(),
            8,
            1e-9,
        );
        assert!(rel(hp.h.as_ref(), from_na(&ht).as_ref()) < 1e-9);
        assert!(rel(hp.b.as_ref(), from_na(&bt).as_ref()) < 1e-9);
        let sq = ldlt_sqrt(hp.h.as_ref(), hp.b.as_ref(), 1e-10);
        assert_eq!(sq.rank(), 21);
        let (h, b) = prior_hb(&sq);
        assert!(rel(from_na(&h).as_ref(), hp.h.as_ref()) < 1e-9);
        assert!(rel(from_na(&b).as_ref(), hp.b.as_ref()) < 1e-9);
        let (q, _) = flat_marg::<f64>(&a, 8);
        assert_eq!(q.rank(), sq.rank());
    }

    /// The SC baseline and its LDLT square root in f32 against the f64 run of the same
    /// rank-deficient problem (a duplicated kept column and a dependent marginalized one): the
    /// same ranks, and Hessians within a tolerance scaled to f32's epsilon.
    #[test]
    fn schur_and_ldlt_sqrt_in_f32_match_f64_on_a_rank_deficient_problem() {
        let a = stacked(8, 60, 30, &[(20, 12)], &[(2, 0, 1)]);
        let a64 = Mat::<f64>::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)]);
        let a32 = Mat::<f32>::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)] as f32);
        let (h64, r64) = HessianPrior::marginalize_stacked(a64.as_ref(), 8, 1e-10, Par::Seq);
        let (h32, r32) = HessianPrior::marginalize_stacked(a32.as_ref(), 8, 1e-5, Par::Seq);
        assert_eq!((r64, r32), (7, 7), "rank of H_μμ");
        // f32 rounding of the input and of the accumulation: measured ≈ 1.5 ε (1.7e-7) for H;
        // 50 ε leaves room for another summation order, not for a lost rank decision.
        let tol = f32::EPSILON as f64 * 50.0;
        let eh = rel(h32.h.as_ref(), h64.h.as_ref());
        let eb = rel(h32.b.as_ref(), h64.b.as_ref());
        assert!(
            eh < tol && eb < tol,
            "SC f32 vs f64: H {eh:.2e}, b {eb:.2e} (tol {tol:.1e})"
        );
        let s64 = ldlt_sqrt(h64.h.as_ref(), h64.b.as_ref(), 1e-10);
        let s32 = ldlt_sqrt(h32.h.as_ref(), h32.b.as_ref(), 1e-5);
        assert_eq!(
            (s64.rank(), s32.rank()),
            (21, 21),
            "rank of the LDLT square root"
        );
        let (hq, bq) = prior_hb(&s32);
        let eh = rel(from_na(&hq).as_ref(), h64.h.as_ref());
        let eb = rel(from_na(&bq).as_ref(), h64.b.as_ref());
        assert!(
            eh < tol && eb < tol,
            "LDLT f32: JᵀJ {eh:.2e}, Jᵀr {eb:.2e} (tol {tol:.1e})"
        );
        // control: the f32 error is really f32's, far above f64's own
        assert!(rel(h32.h.as_ref(), h64.h.as_ref()) > 1e3 * f64::EPSILON);
    }

    /// A chain of relative-position factors (invariant to a global translation: the gauge),
    /// marginalized over 150 steps of a 4-variable sliding window. The flat-QR prior keeps the
    /// gauge in its nullspace in f32; the SC (Hessian) prior's figures are printed.
    fn gauge_chain<S: SqrtScalar>() -> (f64, f64, f64, f64) {
        let (w, steps) = (4usize, 150usize);
        let mut r = rng(9);
        let factor = |r: &mut rand_chacha::ChaCha8Rng| {
            let s = 10f64.powf(r.random_range(-1.0..2.0));
            let wm = DMatrix::<f64>::from_fn(3, 3, |i, j| {
                s * (if i == j { 1.0 } else { 0.0 } + 0.3 * gauss(r))
            });
            let z = DMatrix::<f64>::from_fn(3, 1, |_, _| gauss(r));
            (wm, z)
        };
        use rand::Rng;
        // window variables are 0..w (oldest first); factors (i, j, W, z) on window indices
        let mut factors: Vec<(usize, usize, DMatrix<f64>, DMatrix<f64>)> = Vec::new();
        for j in 1..w {
            for i in j.saturating_sub(2)..j {
                let (wm, z) = factor(&mut r);
                factors.push((i, j, wm, z));
            }
        }
        let nk = 3 * (w - 1);
        let mut sq: SqrtPrior<S> = SqrtPrior {
            j: Mat::zeros(0, 3 * w),
            r: vec![],
        };
        let mut hs: HessianPrior<S> = HessianPrior {
            h: Mat::zeros(3 * w, 3 * w),
            b: Mat::zeros(3 * w, 1),
        };
        let (mut worst_sq, mut worst_sc, mut eig_sq, mut eig_sc) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for _ in 0..steps {
            // stacked rows: prior + factors touching variable 0
            let touching: Vec<_> = factors.iter().filter(|f| f.0 == 0).cloned().collect();
            let rows = sq.rank() + 3 * touching.len();
            let mut a = Mat::<S>::zeros(rows, 3 * w + 1);
            let mut ah = Mat::<S>::zeros(3 * touching.len(), 3 * w + 1);
            for i in 0..sq.rank() {
                for c in 0..3 * w {
                    a[(i, c)] = sq.j[(i, c)];
                }
                a[(i, 3 * w)] = sq.r[i];
            }
            for (t, (i, j, wm, z)) in touching.iter().enumerate() {
                let rz = -(wm * z);
                for p in 0..3 {
                    for q in 0..3 {
                        for (dst, row) in [(&mut a, sq.rank() + 3 * t + p), (&mut ah, 3 * t + p)] {
                            dst[(row, 3 * i + q)] = S::c(-wm[(p, q)]);
                            dst[(row, 3 * j + q)] = S::c(wm[(p, q)]);
                            dst[(row, 3 * w)] = S::c(rz[(p, 0)]);
                        }
                    }
                }
            }
            let mut buf = MemBuffer::new(flat_qr_marginalize_scratch::<S>(rows, 3 * w + 1));
            let (p, _) = flat_qr_marginalize(
                a.as_mut(),
                3,
                RankThreshold::default_for::<S>(),
                Par::Seq,
                MemStack::new(&mut buf),
            );
            // SC: H = prior + factor Hessians, Schur complement on variable 0
            let mut h = hs.h.clone();
            let mut b = hs.b.clone();
            let mut hf = Mat::<S>::zeros(3 * w, 3 * w);
            let mut bf = Mat::<S>::zeros(3 * w, 1);
            crate::schur::hessian_from_stacked(ah.as_ref(), hf.as_mut(), bf.as_mut(), Par::Seq);
            for c in 0..3 * w {
                for i in 0..3 * w {
                    h[(i, c)] += hf[(i, c)];
                }
                b[(c, 0)] += bf[(c, 0)];
            }
            let mut buf = MemBuffer::new(crate::schur::schur_marginalize_scratch::<S>(3 * w, 3));
            let hb = Mat::<S>::from_fn(3 * w, 3 * w + 1, |i, c| {
                if c < 3 * w { h[(i, c)] } else { b[(i, 0)] }
            });
            let mut out = Mat::<S>::zeros(nk, nk + 1);
            crate::schur::schur_marginalize(
                hb.as_ref(),
                3,
                1e-7,
                out.as_mut(),
                Par::Seq,
                MemStack::new(&mut buf),
            );
            let hm = out.as_ref().get(.., ..nk).to_owned();
            let bm = out.as_ref().get(.., nk..).to_owned();
            // gauge: unit translation of all kept variables (x, y, z)
            // ΔE for a unit perturbation scales with ‖H‖ + ‖b‖: report relative to that
            let (hq, bq) = prior_hb(&p);
            let scale_sq = hq.norm() + bq.norm();
            let scale_sc = hm.norm_l2().f64() + bm.norm_l2().f64();
            for d in 0..3 {
                let mut g = vec![0.0; nk];
                for v in 0..w - 1 {
                    g[3 * v + d] = 1.0 / ((w - 1) as f64).sqrt();
                }
                worst_sq =
                    worst_sq.max(gauge::cost_change_sqrt(p.j.as_ref(), &p.r, &g).abs() / scale_sq);
                worst_sc = worst_sc
                    .max(gauge::cost_change_hessian(hm.as_ref(), bm.as_ref(), &g).abs() / scale_sc);
            }
            eig_sq = eig_sq.max(gauge::min_eigenvalue_jtj(p.j.as_ref()).abs() / scale_sq);
            eig_sc = eig_sc.max(gauge::min_eigenvalue(hm.as_ref()).abs() / scale_sc);
            // slide: drop variable 0, renumber, add a new variable with two factors
            factors.retain(|f| f.0 != 0);
            for f in &mut factors {
                f.0 -= 1;
                f.1 -= 1;
            }
            for i in w - 3..w - 1 {
                let (wm, z) = factor(&mut r);
                factors.push((i, w - 1, wm, z));
            }
            sq = SqrtPrior {
                j: Mat::from_fn(p.rank(), 3 * w, |i, c| {
                    if c < nk { p.j[(i, c)] } else { S::c(0.0) }
                }),
                r: p.r,
            };
            hs = HessianPrior {
                h: Mat::from_fn(3 * w, 3 * w, |i, c| {
                    if i < nk && c < nk {
                        hm[(i, c)]
                    } else {
                        S::c(0.0)
                    }
                }),
                b: Mat::from_fn(3 * w, 1, |i, _| if i < nk { bm[(i, 0)] } else { S::c(0.0) }),
            };
        }
        eprintln!(
            "gauge chain {}: max |ΔE_gauge|/(‖H‖+‖b‖): sqrt {worst_sq:.2e}, SC {worst_sc:.2e}; max |σ_min|/(‖H‖+‖b‖): sqrt {eig_sq:.2e}, SC {eig_sc:.2e}",
            S::NAME
        );
        (worst_sq, worst_sc, eig_sq, eig_sc)
    }

    #[test]
    fn gauge_stays_in_the_nullspace_f32() {
        let (dsq, dsc, esq, esc) = gauge_chain::<f32>();
        assert!(
            dsq < 1e-5 && esq < 1e-6,
            "sqrt f32 gauge {dsq:e} eig {esq:e}"
        );
        // seed 001 Fig. 4: in f32 the Hessian (SC) prior leaks into the gauge directions and
        // its smallest eigenvalue leaves zero, by orders of magnitude more than the sqrt prior
        assert!(
            dsq * 1e3 < dsc && esq * 1e3 < esc,
            "f32 gauge error: sqrt {dsq:e} vs SC {dsc:e}; σ_min sqrt {esq:e} vs SC {esc:e}"
        );
    }

    #[test]
    fn gauge_stays_in_the_nullspace_f64() {
        let (dsq, dsc, esq, esc) = gauge_chain::<f64>();
        assert!(
            dsq < 1e-13 && esq < 1e-13 && dsc < 1e-7 && esc < 1e-7,
            "{dsq:e} {esq:e} {dsc:e} {esc:e}"
        );
    }
}
