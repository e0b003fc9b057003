//! The uncertainty of the state, in one of two forms behind one interface: the square-root
//! covariance `U` (upper triangular, `P = UᵀU`, seed 000) or the covariance `P` itself
//! (the EKF baseline). Every operation the filter needs — propagation with cloning,
//! marginalization, the batched update, the Mahalanobis distance, SLAM feature
//! initialization, marginal covariances — is a kernel of `sqrt::filter`.
//!
//! Measurements are passed whitened (unit noise).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{Col, ColRef, Mat, MatRef, Par};
use sqrt::SqrtScalar;
use sqrt::filter::ekf::{
    ekf_augment_feature, ekf_clone, ekf_marginalize, ekf_propagate, ekf_update_joseph,
};
use sqrt::filter::{
    CloneSource, CloneSpec, FilterError, mahalanobis, marginalize_in_place, marginalize_scratch,
    propagate_stack, slam_initialize, srf_update_llt, srf_update_pqr,
};

/// Square-root or covariance form.
#[derive(Clone, Debug)]
pub(crate) enum Cov<S: SqrtScalar> {
    /// `P = UᵀU`, `llt` selects the LLT update instead of the P-QR one; `work` is reused by the
    /// χ² gate ([`small_mahalanobis`]) so that it does not allocate per call.
    Srf {
        u: Mat<S>,
        llt: bool,
        work: Vec<[f64; SMALL_ROWS]>,
    },
    /// Dense symmetric `P`.
    Ekf { p: Mat<S> },
}

/// A feature appended by [`Cov::append_feature`].
pub(crate) struct Appended<S: SqrtScalar> {
    pub df: Col<S>,
    pub h_null: Mat<S>,
    pub r_null: Col<S>,
}

impl<S: SqrtScalar> Cov<S> {
    /// From prior standard deviations (independent states).
    pub fn from_sigmas(sig: &[f64], kind: crate::UpdateKind) -> Self {
        let n = sig.len();
        match kind {
            crate::UpdateKind::Ekf => Cov::Ekf {
                p: Mat::from_fn(n, n, |i, j| {
                    if i == j {
                        S::c(sig[i] * sig[i])
                    } else {
                        S::c(0.0)
                    }
                }),
            },
            k => Cov::Srf {
                u: Mat::from_fn(n, n, |i, j| if i == j { S::c(sig[i]) } else { S::c(0.0) }),
                llt: k == crate::UpdateKind::Llt,
                work: Vec::new(),
            },
        }
    }

    pub fn dim(&self) -> usize {
        match self {
            Cov::Srf { u, .. } => u.ncols(),
            Cov::Ekf { p } => p.ncols(),
        }
    }

    /// Propagation of the leading 15 (IMU) states by `Φ` with noise `Q = W½ᵀW½` (seed 000 eq. 18),
    /// then a clone of the 6 pose states inserted at `at`, plus `j_td · δt_d` when the time
    /// offset is state `td` (clone = pose at `t_cam + t_d`, Li–Mourikis). `w_half` may be zero
    /// (cloning without propagation).
    pub fn propagate_clone(
        &mut self,
        phi: MatRef<'_, S>,
        w_half: MatRef<'_, S>,
        q: MatRef<'_, S>,
        at: usize,
        td: Option<(usize, [S; 6])>,
    ) {
        match self {
            Cov::Srf { u, .. } => {
                let spec = CloneSpec {
                    src: 0..6,
                    at,
                    source: CloneSource::Propagated,
                };
                let mut a = propagate_stack(u.as_ref(), phi, w_half, Some(&spec));
                if let Some((c, j)) = td {
                    debug_assert!(c < at);
                    for (k, &jk) in j.iter().enumerate() {
                        for i in 0..a.nrows() {
                            let v = a[(i, c)];
                            a[(i, at + k)] += jk * v;
                        }
                    }
                }
                let (r, c) = a.shape();
                let mut buf = MemBuffer::new(marginalize_scratch::<S>(r, c, Par::Seq));
                marginalize_in_place(&mut a, &[], Par::Seq, MemStack::new(&mut buf));
                *u = a;
            }
            Cov::Ekf { p } => {
                ekf_propagate(p, phi, q);
                let mut pc = ekf_clone(p.as_ref(), 0..6, at);
                if let Some((c, j)) = td {
                    let n = pc.nrows();
                    for (k, &jk) in j.iter().enumerate() {
                        for i in 0..n {
                            let v = pc[(i, c)];
                            pc[(i, at + k)] += jk * v;
                        }
                    }
                    for (k, &jk) in j.iter().enumerate() {
                        for i in 0..n {
                            let v = pc[(c, i)];
                            pc[(at + k, i)] += jk * v;
                        }
                    }
                }
                *p = pc;
            }
        }
    }

    /// Removes the states `drop` (sorted, unique), seed 000 eq. 19.
    pub fn marginalize(&mut self, drop: &[usize]) {
        if drop.is_empty() {
            return;
        }
        match self {
            Cov::Srf { u, .. } => {
                let (r, c) = u.shape();
                let mut buf = MemBuffer::new(marginalize_scratch::<S>(r, c, Par::Seq));
                marginalize_in_place(u, drop, Par::Seq, MemStack::new(&mut buf));
            }
            Cov::Ekf { p } => *p = ekf_marginalize(p.as_ref(), drop),
        }
    }

    /// The batched update with whitened `(H, r)`; returns `δx` and cond(F) (SRF) or NaN.
    pub fn update(
        &mut self,
        h: MatRef<'_, S>,
        r: ColRef<'_, S>,
    ) -> Result<(Col<S>, f64), FilterError> {
        match self {
            Cov::Srf { u, llt, .. } => {
                let (dx, info) = if *llt {
                    srf_update_llt(u, h, r)?
                } else {
                    srf_update_pqr(u, h, r)?
                };
                Ok((dx, info.cond_f))
            }
            Cov::Ekf { p } => Ok((ekf_update_joseph(p, h, r)?, f64::NAN)),
        }
    }

    /// Mahalanobis distance `rᵀ(HPHᵀ + I)⁻¹r` of whitened `(H, r)` (seed 000 eq. 28).
    pub fn mahalanobis(&mut self, h: MatRef<'_, S>, r: ColRef<'_, S>) -> Result<f64, FilterError> {
        match self {
            Cov::Srf { u, work, .. } => {
                if h.nrows() > SMALL_ROWS {
                    return Ok(mahalanobis(h, u.as_ref(), r)?.f64());
                }
                small_mahalanobis(u.as_ref(), h, r, work)
            }
            Cov::Ekf { p } => {
                // only the touched leading k columns of H enter (HPHᵀ over P[..k, ..k])
                let m = h.nrows();
                let k = sqrt::filter::touched_cols(h);
                let hk = h.subcols(0, k);
                let t = hk * p.as_ref().submatrix(0, 0, k, k);
                let mut s = nalgebra::DMatrix::<f64>::identity(m, m);
                for i in 0..m {
                    for j in 0..=i {
                        let mut acc = 0.0;
                        for l in 0..k {
                            acc += t[(i, l)].f64() * hk[(j, l)].f64();
                        }
                        s[(i, j)] += acc;
                        if i != j {
                            s[(j, i)] += acc;
                        }
                    }
                }
                let rr = nalgebra::DVector::<f64>::from_fn(m, |i, _| r[i].f64());
                let c = nalgebra::Cholesky::new(s).ok_or(FilterError::NotPositiveDefinite {
                    what: "innovation covariance",
                })?;
                Ok(rr.dot(&c.solve(&rr)))
            }
        }
    }

    /// Appends a feature of `p` states last from whitened `r = H_x δx + H_f δf + n`
    /// (seed 000 eqs. 24–27 / OpenVINS `initialize_invertible`).
    pub fn append_feature(
        &mut self,
        hx: MatRef<'_, S>,
        hf: MatRef<'_, S>,
        r: ColRef<'_, S>,
    ) -> Result<Appended<S>, FilterError> {
        match self {
            Cov::Srf { u, .. } => {
                let s = slam_initialize(u.as_ref(), hx, hf, r)?;
                *u = s.u;
                Ok(Appended {
                    df: s.df,
                    h_null: s.h_null,
                    r_null: s.r_null,
                })
            }
            Cov::Ekf { p } => {
                let (pa, df, h_null, r_null) = ekf_augment_feature(p.as_ref(), hx, hf, r)?;
                *p = pa;
                Ok(Appended { df, h_null, r_null })
            }
        }
    }

    /// Marginal covariance of the states `c0..c0 + k` (f64).
    pub fn marginal(&self, c0: usize, k: usize) -> Vec<Vec<f64>> {
        let mut out = vec![vec![0.0; k]; k];
        match self {
            Cov::Srf { u, .. } => {
                let rows = (c0 + k).min(u.nrows());
                for (a, oa) in out.iter_mut().enumerate() {
                    for (b, ob) in oa.iter_mut().enumerate() {
                        let mut s = 0.0;
                        for i in 0..rows {
                            s += u[(i, c0 + a)].f64() * u[(i, c0 + b)].f64();
                        }
                        *ob = s;
                    }
                }
            }
            Cov::Ekf { p } => {
                for (a, oa) in out.iter_mut().enumerate() {
                    for (b, ob) in oa.iter_mut().enumerate() {
                        *ob = p[(c0 + a, c0 + b)].f64();
                    }
                }
            }
        }
        out
    }

    /// The full covariance `P` (f64).
    pub fn covariance(&self) -> Vec<Vec<f64>> {
        self.marginal(0, self.dim())
    }
}

/// Largest row count of [`small_mahalanobis`] (SLAM re-observations, short MSCKF tracks).
const SMALL_ROWS: usize = 4;

/// Mahalanobis distance `rᵀ(AAᵀ + I)⁻¹r`, `A = HUᵀ`, of at most [`SMALL_ROWS`] whitened rows, in
/// f64 and without allocating once `a` (a reused buffer for the rows of `Aᵀ`, padded to
/// [`SMALL_ROWS`]) has grown. SLAM and MSCKF rows touch few columns `j` of `H`, so only those
/// enter: `A[:, c] += H[:, j]·U[c, j]` for `c ≤ j` (`U` upper, its column `j` contiguous);
/// `AAᵀ + I` is factored as a 4 × 4 Cholesky padded with the identity (seed 000 eq. 28).
fn small_mahalanobis<S: SqrtScalar>(
    u: MatRef<'_, S>,
    h: MatRef<'_, S>,
    r: ColRef<'_, S>,
    a: &mut Vec<[f64; SMALL_ROWS]>,
) -> Result<f64, FilterError> {
    let (m, n) = h.shape();
    assert!(m <= SMALL_ROWS && r.nrows() == m && u.nrows() == n);
    let z = S::c(0.0);
    a.clear();
    for j in 0..n {
        let col = h.col(j);
        if col.iter().all(|&v| v == z) {
            continue;
        }
        let mut hj = [0.0f64; SMALL_ROWS];
        for (i, v) in hj.iter_mut().enumerate().take(m) {
            *v = col[i].f64();
        }
        if a.len() <= j {
            a.resize(j + 1, [0.0; SMALL_ROWS]);
        }
        let uj = u
            .col(j)
            .try_as_col_major()
            .expect("U is column-major")
            .as_slice();
        for (ac, &ucj) in a.iter_mut().zip(uj) {
            let ucj = ucj.f64();
            for (x, &hv) in ac.iter_mut().zip(&hj) {
                *x += hv * ucj;
            }
        }
    }
    // S = I + AAᵀ; the padding rows stay those of the identity
    let mut s = [[0.0f64; SMALL_ROWS]; SMALL_ROWS];
    for (i, si) in s.iter_mut().enumerate() {
        si[i] = 1.0;
    }
    for ac in a.iter() {
        for (si, &ai) in s.iter_mut().zip(ac) {
            for (sil, &al) in si.iter_mut().zip(ac) {
                *sil += ai * al;
            }
        }
    }
    let sm = nalgebra::Matrix4::<f64>::from_fn(|i, l| s[i][l]);
    let mut rr = nalgebra::Vector4::<f64>::zeros();
    for i in 0..m {
        rr[i] = r[i].f64();
    }
    let c = nalgebra::Cholesky::new(sm).ok_or(FilterError::NotPositiveDefinite {
        what: "innovation covariance",
    })?;
    Ok(rr.dot(&c.solve(&rr)))
}
