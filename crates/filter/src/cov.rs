//! The uncertainty of the state, in one of two forms behind one interface: the square-root
//! covariance `U` (upper triangular, `P = UᵀU`, seed 000) or the covariance `P` itself
//! (the EKF baseline). Every operation the filter needs — propagation with cloning,
//! marginalization, the batched update, the Mahalanobis distance, SLAM feature
//! initialization, marginal covariances — is a kernel of `sqrt::filter`.
//!
//! Measurements are passed whitened (unit noise).

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::{Col, ColRef, Mat, MatRef, Par};
use sqrt::SqrtScalar;
use sqrt::filter::ekf::{
    ekf_augment_feature, ekf_clone, ekf_marginalize, ekf_propagate, ekf_update_joseph,
};
use sqrt::filter::{
    CloneSource, CloneSpec, FilterError, hut_into, mahalanobis_in_place, mahalanobis_scratch,
    marginalize_in_place, marginalize_scratch, propagate_in_place, propagate_scratch,
    slam_initialize_in_place, slam_initialize_scratch, srf_update_llt_in_place,
    srf_update_llt_scratch, srf_update_pqr_in_place, srf_update_pqr_scratch, touched_cols,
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
        /// The propagation stack, swapped with `u` after its QR (capacity kept).
        spare: Mat<S>,
        /// `H Uᵀ` of the χ² gate for more than [`SMALL_ROWS`] rows.
        hut: Mat<S>,
        /// Workspace of every kernel, grown to the largest request.
        buf: GrowBuf,
    },
    /// Dense symmetric `P`.
    Ekf { p: Mat<S> },
    /// Square-root information `Λ = RᵀR` (the SRIF baseline of seed 000 Table III / Fig. 4).
    Srif(Srif<S>),
}

/// The SRIF's state. Right after cloning, the newest clone *is* the propagated IMU pose (plus
/// `j·δt_d`): the covariance is singular there and the information form cannot hold it. So the
/// newest clone is kept implicit (`alias`) and `R` spans the other states; Jacobians on its
/// columns are folded onto the IMU pose (and t_d), and it is made a state of its own at the next
/// propagation, where the process noise separates it from the new IMU pose
/// ([`sqrt::filter::srif_propagate`] with `keep`). In exact arithmetic this is the EKF.
/// The implicit newest clone of the SRIF: its column, and the time-offset state with its
/// coupling `j` (clone = IMU pose + `j·δt_d`).
type Alias<S> = (usize, Option<(usize, [S; 6])>);

#[derive(Clone, Debug)]
pub(crate) struct Srif<S: SqrtScalar> {
    /// Upper-triangular square-root information over the explicit states.
    r: Mat<S>,
    /// The implicit newest clone: `(column in the full state, t_d coupling)`.
    alias: Option<Alias<S>>,
    /// `P` of the explicit states (f64), computed on demand for the χ² gate.
    p: Option<Mat<f64>>,
}

impl<S: SqrtScalar> Srif<S> {
    fn dim(&self) -> usize {
        self.r.ncols() + if self.alias.is_some() { 6 } else { 0 }
    }

    /// Columns of the full state → the explicit ones: `H_int = H T` with `x = T x_int`.
    fn fold(&self, h: MatRef<'_, S>) -> Mat<S> {
        let Some((at, td)) = self.alias else {
            return h.to_owned();
        };
        let (m, n) = h.shape();
        let mut out = Mat::<S>::from_fn(
            m,
            n - 6,
            |i, j| {
                if j < at { h[(i, j)] } else { h[(i, j + 6)] }
            },
        );
        for k in 0..6 {
            for i in 0..m {
                let v = h[(i, at + k)];
                out[(i, k)] += v;
                if let Some((c, jt)) = td {
                    out[(i, c)] += v * jt[k];
                }
            }
        }
        out
    }

    /// Explicit increment → full-state increment (`δx = T δx_int`).
    fn unfold(&self, dx: Col<S>) -> Col<S> {
        let Some((at, td)) = self.alias else {
            return dx;
        };
        let n = dx.nrows() + 6;
        Col::from_fn(n, |i| {
            if i < at {
                dx[i]
            } else if i < at + 6 {
                let k = i - at;
                dx[k] + td.map_or(S::c(0.0), |(c, jt)| jt[k] * dx[c])
            } else {
                dx[i - 6]
            }
        })
    }

    /// The rows of `T` for the full-state indices `c0..c0 + k` (f64).
    fn t_rows(&self, c0: usize, k: usize) -> Mat<f64> {
        let n = self.r.ncols();
        let mut t = Mat::<f64>::zeros(k, n);
        for (a, e) in (c0..c0 + k).enumerate() {
            match self.alias {
                Some((at, td)) if (at..at + 6).contains(&e) => {
                    t[(a, e - at)] = 1.0;
                    if let Some((c, jt)) = td {
                        t[(a, c)] += jt[e - at].f64();
                    }
                }
                Some((at, _)) if e >= at + 6 => t[(a, e - 6)] = 1.0,
                _ => t[(a, e)] = 1.0,
            }
        }
        t
    }
}

/// A kernel workspace that only grows: no allocation once it has seen the largest request.
#[derive(Default)]
pub(crate) struct GrowBuf {
    buf: Option<MemBuffer>,
    bytes: usize,
    align: usize,
}

impl GrowBuf {
    /// A stack of at least `req` (reallocated, with 50 % headroom, only when `req` is larger).
    pub fn stack(&mut self, req: StackReq) -> &mut MemStack {
        if self.buf.is_none() || req.size_bytes() > self.bytes || req.align_bytes() > self.align {
            let req = req.or(StackReq::new::<u8>(self.bytes + self.bytes / 2));
            self.bytes = req.size_bytes();
            self.align = req.align_bytes();
            self.buf = Some(MemBuffer::new(req));
        }
        MemStack::new(self.buf.as_mut().expect("just set"))
    }
}

impl Clone for GrowBuf {
    /// A fresh, empty workspace (contents are scratch).
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for GrowBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GrowBuf({} bytes)", self.bytes)
    }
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
            crate::UpdateKind::Srif => Cov::Srif(Srif {
                r: Mat::from_fn(n, n, |i, j| {
                    if i == j {
                        S::c(1.0 / sig[i])
                    } else {
                        S::c(0.0)
                    }
                }),
                alias: None,
                p: None,
            }),
            k => Cov::Srf {
                u: Mat::from_fn(n, n, |i, j| if i == j { S::c(sig[i]) } else { S::c(0.0) }),
                llt: k == crate::UpdateKind::Llt,
                work: Vec::new(),
                spare: Mat::new(),
                hut: Mat::new(),
                buf: GrowBuf::default(),
            },
        }
    }

    /// Reserves room for `n` states and `m` update rows, so that the square-root form's
    /// per-frame operations do not allocate (the baselines allocate).
    pub fn reserve(&mut self, n: usize, m: usize) {
        if let Cov::Srf {
            u, spare, hut, buf, ..
        } = self
        {
            u.reserve(n + 15, n + 15);
            spare.reserve(n + 15, n + 15);
            hut.reserve(m.min(4 * n), n);
            let _ = buf.stack(StackReq::any_of(&[
                marginalize_scratch::<S>(n + 15, n + 6, Par::Seq),
                srf_update_pqr_scratch::<S>(n, m, Par::Seq),
                srf_update_llt_scratch::<S>(n, m, Par::Seq),
            ]));
        }
    }

    pub fn dim(&self) -> usize {
        match self {
            Cov::Srf { u, .. } => u.ncols(),
            Cov::Ekf { p } => p.ncols(),
            Cov::Srif(f) => f.dim(),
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
    ) -> Result<(), FilterError> {
        match self {
            Cov::Srf { u, spare, buf, .. } => {
                let spec = CloneSpec {
                    src: 0..6,
                    at,
                    source: CloneSource::Propagated,
                };
                let (n, ni) = (u.nrows(), phi.nrows());
                let st = buf.stack(propagate_scratch::<S>(n, ni, 6, Par::Seq));
                let couple = td.as_ref().map(|(c, j)| (*c, &j[..]));
                propagate_in_place(u, spare, phi, w_half, Some(&spec), couple, Par::Seq, st);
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
            Cov::Srif(f) => {
                let z = S::c(0.0);
                let no_noise = (0..w_half.nrows()).all(|i| w_half[(i, i)] == z);
                if no_noise {
                    // cloning without propagation (the first frame): y = x_I, the clone stays
                    // implicit; a second implicit clone at the same time cannot be held
                    let identity = (0..15).all(|i| {
                        (0..15).all(|j| phi[(i, j)] == if i == j { S::c(1.0) } else { z })
                    });
                    if f.alias.is_some() || !identity {
                        return Err(FilterError::NotPositiveDefinite {
                            what: "SRIF cloning without process noise",
                        });
                    }
                } else {
                    let keep = f
                        .alias
                        .map(|(a, t)| sqrt::filter::KeepPose { at: a, td: t });
                    f.r = sqrt::filter::srif_propagate(f.r.as_ref(), phi, w_half, keep)?;
                }
                f.alias = Some((at, td));
                f.p = None;
            }
        }
        Ok(())
    }

    /// Removes the states `drop` (sorted, unique), seed 000 eq. 19.
    pub fn marginalize(&mut self, drop: &[usize]) {
        if drop.is_empty() {
            return;
        }
        match self {
            Cov::Srf { u, buf, .. } => {
                let (r, c) = u.shape();
                let st = buf.stack(marginalize_scratch::<S>(r, c, Par::Seq));
                marginalize_in_place(u, drop, Par::Seq, st);
            }
            Cov::Ekf { p } => *p = ekf_marginalize(p.as_ref(), drop),
            Cov::Srif(f) => {
                // the implicit clone is a function of other states: dropping it is forgetting it
                let mut int = Vec::with_capacity(drop.len());
                for &d in drop {
                    match f.alias {
                        Some((at, _)) if (at..at + 6).contains(&d) => {}
                        Some((at, _)) if d >= at + 6 => int.push(d - 6),
                        _ => int.push(d),
                    }
                }
                if let Some((at, _)) = f.alias
                    && drop.iter().any(|d| (at..at + 6).contains(d))
                {
                    debug_assert!((at..at + 6).all(|d| drop.contains(&d)));
                    f.alias = None;
                }
                if !int.is_empty() {
                    f.r = sqrt::filter::srif_marginalize(f.r.as_ref(), &int);
                }
                f.p = None;
            }
        }
    }

    /// The batched update with whitened `(H, r)`; returns `δx` and cond(F) (SRF), cond(R)
    /// (SRIF) or NaN (EKF).
    #[cfg(test)]
    pub fn update(
        &mut self,
        h: MatRef<'_, S>,
        r: ColRef<'_, S>,
    ) -> Result<(Col<S>, f64), FilterError> {
        let mut dx = Col::zeros(0);
        let c = self.update_into(h, r, &mut dx)?;
        Ok((dx, c))
    }

    /// [`Cov::update`] writing `δx` into `dx` (resized; the SRF allocates nothing once warm).
    pub fn update_into(
        &mut self,
        h: MatRef<'_, S>,
        r: ColRef<'_, S>,
        dx: &mut Col<S>,
    ) -> Result<f64, FilterError> {
        let n = self.dim();
        dx.resize_with(n, |_| S::c(0.0));
        dx.fill(S::c(0.0));
        let put = |dx: &mut Col<S>, v: Col<S>| dx.copy_from(&v);
        match self {
            Cov::Srf { u, llt, buf, .. } => {
                let m = h.nrows();
                let info = if *llt {
                    let st = buf.stack(srf_update_llt_scratch::<S>(n, m, Par::Seq));
                    srf_update_llt_in_place(u.as_mut(), h, r, dx.as_mut(), Par::Seq, st)?
                } else {
                    let st = buf.stack(srf_update_pqr_scratch::<S>(n, m, Par::Seq));
                    srf_update_pqr_in_place(u.as_mut(), h, r, dx.as_mut(), Par::Seq, st)?
                };
                Ok(info.cond_f)
            }
            Cov::Ekf { p } => {
                put(dx, ekf_update_joseph(p, h, r)?);
                Ok(f64::NAN)
            }
            Cov::Srif(f) => {
                let hi = f.fold(h);
                let (d, info) = sqrt::filter::srif_update(&mut f.r, hi.as_ref(), r)?;
                f.p = None;
                put(dx, f.unfold(d));
                Ok(info.cond_f)
            }
        }
    }

    /// Mahalanobis distance `rᵀ(HPHᵀ + I)⁻¹r` of whitened `(H, r)` (seed 000 eq. 28).
    pub fn mahalanobis(&mut self, h: MatRef<'_, S>, r: ColRef<'_, S>) -> Result<f64, FilterError> {
        match self {
            Cov::Srf {
                u, work, hut, buf, ..
            } => {
                let m = h.nrows();
                if m > SMALL_ROWS {
                    let k = touched_cols(h);
                    hut.resize_with(m, k, |_, _| S::c(0.0));
                    hut_into(hut.as_mut(), h.subcols(0, k), u.as_ref(), Par::Seq);
                    let st = buf.stack(mahalanobis_scratch::<S>(m, Par::Seq));
                    return Ok(mahalanobis_in_place(hut.as_ref(), r, Par::Seq, st)?.f64());
                }
                small_mahalanobis(u.as_ref(), h, r, work)
            }
            Cov::Srif(f) => {
                let hi = f.fold(h);
                if f.p.is_none() {
                    let n = f.r.ncols();
                    let eye = Mat::<f64>::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 });
                    f.p = Some(sqrt::filter::srif_covariance_of(f.r.as_ref(), eye.as_ref()));
                }
                let p = f.p.as_ref().expect("just set");
                let h64 = Mat::<f64>::from_fn(hi.nrows(), hi.ncols(), |i, j| hi[(i, j)].f64());
                let r64 = Col::<f64>::from_fn(r.nrows(), |i| r[i].f64());
                dense_mahalanobis(h64.as_ref(), p.as_ref(), r64.as_ref())
            }
            Cov::Ekf { p } => dense_mahalanobis(h, p.as_ref(), r),
        }
    }

    /// [`Cov::append_feature`] on the caller's buffers: returns `df`, and leaves the nullspace
    /// rows in rows `0..m − p` of `hx` and `r` (`hf` is overwritten). The square-root form
    /// allocates nothing once `U` has room for the feature ([`slam_initialize_in_place`]).
    pub fn append_feature_in_place(
        &mut self,
        hx: &mut Mat<S>,
        hf: &mut Mat<S>,
        r: &mut Col<S>,
    ) -> Result<[S; 3], FilterError> {
        let (m, p) = hf.shape();
        assert_eq!(p, 3, "features are 3-D");
        let n = hx.ncols();
        let mut df = [S::c(0.0); 3];
        if let Cov::Srf { u, buf, .. } = self {
            let st = buf.stack(slam_initialize_scratch::<S>(n, m, p));
            let mut dfc = [S::c(0.0); 3];
            {
                let dcol = faer::col::ColMut::from_slice_mut(&mut dfc);
                slam_initialize_in_place(u, hx.as_mut(), hf.as_mut(), r.as_mut(), dcol, st)?;
            }
            return Ok(dfc);
        }
        let a = self.append_feature(hx.as_ref(), hf.as_ref(), r.as_ref())?;
        for (k, v) in df.iter_mut().enumerate() {
            *v = a.df[k];
        }
        hx.as_mut()
            .submatrix_mut(0, 0, m - p, n)
            .copy_from(a.h_null.as_ref());
        r.as_mut()
            .subrows_mut(0, m - p)
            .copy_from(a.r_null.as_ref());
        Ok(df)
    }

    /// Appends a feature of `p` states last from whitened `r = H_x δx + H_f δf + n`
    /// (seed 000 eqs. 24–27 / OpenVINS `initialize_invertible`).
    pub fn append_feature(
        &mut self,
        hx: MatRef<'_, S>,
        hf: MatRef<'_, S>,
        r: ColRef<'_, S>,
    ) -> Result<Appended<S>, FilterError> {
        if matches!(self, Cov::Srf { .. }) {
            // the production path ([`Cov::append_feature_in_place`]) on copies
            let (m, p) = hf.shape();
            let n = hx.ncols();
            let (mut hx2, mut hf2, mut r2) = (hx.to_owned(), hf.to_owned(), r.to_owned());
            let df = self.append_feature_in_place(&mut hx2, &mut hf2, &mut r2)?;
            return Ok(Appended {
                df: Col::from_fn(p, |k| df[k]),
                h_null: hx2.as_ref().submatrix(0, 0, m - p, n).to_owned(),
                r_null: r2.as_ref().subrows(0, m - p).to_owned(),
            });
        }
        match self {
            Cov::Srf { .. } => unreachable!("handled above"),
            Cov::Ekf { p } => {
                let (pa, df, h_null, r_null) = ekf_augment_feature(p.as_ref(), hx, hf, r)?;
                *p = pa;
                Ok(Appended { df, h_null, r_null })
            }
            Cov::Srif(f) => {
                let (rn, df, h_null, r_null) = {
                    let fr = &*f;
                    sqrt::filter::srif_append_feature(fr.r.as_ref(), |h| fr.fold(h), hx, hf, r)?
                };
                f.r = rn;
                f.p = None;
                Ok(Appended { df, h_null, r_null })
            }
        }
    }

    /// `P[i, j]` (f64) of the square-root and covariance forms, for `i, j < hi`: `U`'s columns
    /// are zero below their diagonal, so only rows `< hi` enter. `None` for the SRIF.
    fn entry(&self, i: usize, j: usize, hi: usize) -> Option<f64> {
        match self {
            Cov::Srf { u, .. } => {
                let rows = hi.min(u.nrows());
                Some((0..rows).map(|r| u[(r, i)].f64() * u[(r, j)].f64()).sum())
            }
            Cov::Ekf { p } => Some(p[(i, j)].f64()),
            Cov::Srif(_) => None,
        }
    }

    /// The variance `P[j, j]` of state `j` (f64; allocates only in the SRIF).
    pub fn variance(&self, j: usize) -> f64 {
        self.entry(j, j, j + 1)
            .unwrap_or_else(|| self.marginal(j, 1)[0][0])
    }

    /// Marginal covariance of the states `c0..c0 + k` (f64).
    pub fn marginal(&self, c0: usize, k: usize) -> Vec<Vec<f64>> {
        let mut out = vec![vec![0.0; k]; k];
        match self {
            Cov::Srf { .. } | Cov::Ekf { .. } => {
                for (a, oa) in out.iter_mut().enumerate() {
                    for (b, ob) in oa.iter_mut().enumerate() {
                        *ob = self.entry(c0 + a, c0 + b, c0 + k).unwrap_or(f64::NAN);
                    }
                }
            }
            Cov::Srif(f) => {
                let t = f.t_rows(c0, k);
                let pk = sqrt::filter::srif_covariance_of(f.r.as_ref(), t.as_ref());
                for (a, oa) in out.iter_mut().enumerate() {
                    for (b, ob) in oa.iter_mut().enumerate() {
                        *ob = pk[(a, b)];
                    }
                }
            }
        }
        out
    }

    /// Marginal covariance of the 6 states at `c0` (f64), without allocating in the
    /// square-root and covariance forms (the pose covariance of every estimate).
    pub fn marginal6(&self, c0: usize) -> [[f64; 6]; 6] {
        let mut out = [[0.0; 6]; 6];
        match self {
            Cov::Srf { .. } | Cov::Ekf { .. } => {
                for (a, oa) in out.iter_mut().enumerate() {
                    for (b, ob) in oa.iter_mut().enumerate() {
                        *ob = self.entry(c0 + a, c0 + b, c0 + 6).unwrap_or(f64::NAN);
                    }
                }
            }
            Cov::Srif(_) => {
                for (oa, ma) in out.iter_mut().zip(self.marginal(c0, 6)) {
                    oa.copy_from_slice(&ma);
                }
            }
        }
        out
    }

    /// Books the form's numerical health into `diag.health` after an update (frame `frame`):
    /// every frame the smallest diagonal, `srf_min_abs_diag_u` (`|U_ii|`; `P = UᵀU` is singular
    /// iff one is zero) or `ekf_min_diag_p` (`P_ii`), NaN when an entry is not finite; every
    /// [`HEALTH_EIG_EVERY`] frames `cov_rel_min_eig`, `λ_min / λ_max` of `P` in f64 (SRF: from
    /// the singular values of `U`, never negative; EKF: from `P`'s eigenvalues), counting
    /// `counters["cov_indefinite"]` when below [`INDEFINITE_REL`]. `P` is singular by
    /// construction right after cloning (the newest clone is a copy of the IMU pose), so its
    /// smallest eigenvalue is rounding noise around zero; an f32 EKF's goes negative.
    /// `eig_every` = 0 turns the eigenvalue check off (it allocates; the counting-allocator
    /// test does so); the SRIF books `srif_min_abs_diag_r` (`Λ = RᵀR`).
    pub fn track_health(
        &self,
        diag: &mut backend::Diagnostics,
        t_ns: i64,
        frame: u64,
        eig_every: u64,
    ) {
        let eig = eig_every > 0 && frame.is_multiple_of(eig_every);
        // a square-root factor: smallest |diagonal|, λ ratio of its Gram matrix from its SVD
        let triangular = |r: MatRef<'_, S>| {
            let n = r.ncols();
            let finite = (0..n).all(|j| (0..=j).all(|i| r[(i, j)].f64().is_finite()));
            let min = (0..n)
                .map(|i| r[(i, i)].f64().abs())
                .fold(f64::INFINITY, f64::min);
            let rel = (eig && finite).then(|| sqrt::gauge::relative_min_eigenvalue_jtj(r));
            (min, finite, rel)
        };
        let (name, (min, finite, rel)) = match self {
            Cov::Srf { u, .. } => ("srf_min_abs_diag_u", triangular(u.as_ref())),
            Cov::Ekf { p } => {
                let n = p.ncols();
                let finite = (0..n).all(|j| (0..n).all(|i| p[(i, j)].f64().is_finite()));
                let min = (0..n)
                    .map(|i| p[(i, i)].f64())
                    .fold(f64::INFINITY, f64::min);
                let rel = (eig && finite).then(|| sqrt::gauge::relative_min_eigenvalue(p.as_ref()));
                ("ekf_min_diag_p", (min, finite, rel))
            }
            Cov::Srif(f) => ("srif_min_abs_diag_r", triangular(f.r.as_ref())),
        };
        diag.track_min(name, t_ns, if finite { min } else { f64::NAN });
        if eig {
            let rel = rel.unwrap_or(f64::NAN);
            if rel < INDEFINITE_REL {
                diag.count("cov_indefinite", 1);
            }
            diag.track_min("cov_rel_min_eig", t_ns, rel);
        }
    }

    /// The full covariance `P` (f64).
    pub fn covariance(&self) -> Vec<Vec<f64>> {
        self.marginal(0, self.dim())
    }
}

/// `rᵀ(HPHᵀ + I)⁻¹r` of whitened `(H, r)` against a dense `P` (the EKF's, the SRIF's in f64):
/// only the leading columns `H` touches enter; `H P` in `T`, the innovation covariance and its
/// Cholesky factor in f64.
fn dense_mahalanobis<T: SqrtScalar>(
    h: MatRef<'_, T>,
    p: MatRef<'_, T>,
    r: ColRef<'_, T>,
) -> Result<f64, FilterError> {
    let m = h.nrows();
    let k = touched_cols(h);
    let hk = h.subcols(0, k);
    let t = hk * p.submatrix(0, 0, k, k);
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

/// The covariance's smallest eigenvalue is taken every this many frames by default (an O(n³)
/// decomposition, see [`Cov::track_health`]; `FilterConfig::health_eig_every`).
pub const HEALTH_EIG_EVERY: u64 = 100;

/// `λ_min / λ_max` below this counts as indefinite (`counters["cov_indefinite"]`): beyond the
/// f64 eigen solver's own error on a singular `P` (about 1e-15), within f32 rounding (1e-7).
pub const INDEFINITE_REL: f64 = -1e-10;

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
