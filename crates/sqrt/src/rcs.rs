//! Reduced camera system (seed 001 §3.1.4, §5): dense normal equations of the pose columns
//! after landmark elimination, LM damping and an LDLT solve.
//!
//! [`accumulate`] forms `H = Σ (Q2ᵀJp)ᵀ(Q2ᵀJp)`, `b = Σ (Q2ᵀJp)ᵀQ2ᵀr` over all landmark blocks
//! (or `Σ H̃`, `Σ b̃` of Schur blocks), sequentially or with rayon (`faer::Par`). The reduction is deterministic: the blocks are cut into a fixed number of
//! contiguous chunks ([`RCS_CHUNKS`], independent of the thread count), each chunk is summed in
//! block order into its own accumulator, and the chunks are combined by a fixed pairwise tree.
//! Results are therefore bit-identical whatever the pool size or timing.

use crate::SqrtScalar;
use crate::landmark::{BlockState, LM_DIM, LandmarkBlock, POSE_DIM};
use crate::smoother_error::SmootherError;
use crate::util::{normal_equations_into, zero};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::mat::AsMatMut;
use faer::reborrow::ReborrowMut;
use faer::{Mat, MatMut, MatRef, Par};
use nalgebra::DMatrix;

/// Number of chunks the blocks are cut into (fixed: determinism does not depend on threads).
pub const RCS_CHUNKS: usize = 4;
/// From this many columns on the RCS is solved with faer's LDLT, below with nalgebra's
/// Cholesky (measured in `benches/benches/sqrt_smoother.rs`, see the crossover rows there).
pub const LDLT_FAER_MIN_COLS: usize = 40;

/// Row stride a block's local system reserves at least (12 poses: 72 pose columns and the
/// landmark's, aligned).
const LOCAL_STRIDE: usize = 80;
/// Entries a block's local system reserves at least: 72 pose rows of [`LOCAL_STRIDE`].
const LOCAL_RESERVE: usize = 72 * LOCAL_STRIDE;

/// A block's dense local system over its `p = 6k` pose columns: the lower triangle of `H`
/// row-major (`h[i·ld + j]`, `j ≤ i`) and `b`. Reused across blocks and frames.
#[derive(Clone, Debug, Default)]
pub struct LocalSystem<S> {
    /// Row-major lower triangle of `H` (`p` rows, stride `ld`).
    pub h: Vec<S>,
    /// Row stride of `h`.
    pub ld: usize,
    /// `b`, at least `p` entries.
    pub b: Vec<S>,
}

/// Something that contributes a dense local system over its pose slots to the RCS.
pub trait RcsBlock<S: SqrtScalar>: Sync {
    /// Global column offset of each 6-column pose slot.
    fn pose_offsets(&self) -> &[usize];
    /// Writes the local system (replacing `out`'s contents, growing its buffers on first use).
    fn local_system(&self, out: &mut LocalSystem<S>) -> Result<(), SmootherError>;
}

impl<S: SqrtScalar> RcsBlock<S> for LandmarkBlock<S> {
    fn pose_offsets(&self) -> &[usize] {
        LandmarkBlock::pose_offsets(self)
    }
    /// Nullspace Gram `(Q2ᵀJp)ᵀ(Q2ᵀJp)`, `(Q2ᵀJp)ᵀQ2ᵀr` (needs a factored or damped block),
    /// by the SIMD kernel [`crate::kernels::gram_rows`] on the row-major nullspace rows.
    fn local_system(&self, out: &mut LocalSystem<S>) -> Result<(), SmootherError> {
        if self.state() == BlockState::Linearized {
            return Err(SmootherError::WrongState {
                op: "RCS accumulation",
                needed: "Factored or Damped",
                actual: "Linearized",
            });
        }
        let (st, p, rc) = (self.stride(), self.n_pose_cols(), self.r_col());
        if out.h.len() < p * st {
            // room for 12 poses at least, so that a landmark seen by more poses than any
            // before does not reallocate once the window has filled
            crate::util::reserve_vec_with_headroom(&mut out.h, p * st, LOCAL_RESERVE);
            out.h.resize(p * st, zero());
        }
        if out.b.len() < st {
            crate::util::reserve_vec_with_headroom(&mut out.b, st, LOCAL_STRIDE);
            out.b.resize(st, zero());
        }
        out.ld = st;
        crate::kernels::gram_rows(
            self.nullspace_rows(),
            self.n_rows() - LM_DIM,
            st,
            p,
            rc,
            &mut out.h,
            &mut out.b,
        );
        Ok(())
    }
}

/// Dense reduced camera system `H δx = −b` over `n` columns.
#[derive(Clone, Debug)]
pub struct Rcs<S: SqrtScalar> {
    /// `n × n`; only the lower triangle is authoritative.
    pub h: Mat<S>,
    /// `n × 1`.
    pub b: Mat<S>,
}

struct Chunk<S: SqrtScalar> {
    local: LocalSystem<S>,
    /// first error of this chunk's blocks (reported in chunk order: deterministic)
    err: Option<SmootherError>,
    /// accumulated H, **upper** triangle (col-major), i.e. the lower triangle row-major
    h: Mat<S>,
    b: Mat<S>,
}

/// Per-chunk accumulators and local buffers, reused across frames.
pub struct RcsWorkspace<S: SqrtScalar> {
    chunks: Vec<Chunk<S>>,
}

impl<S: SqrtScalar> Default for RcsWorkspace<S> {
    fn default() -> Self {
        Self { chunks: Vec::new() }
    }
}

/// Adds a local system into the chunk accumulator (upper triangle, so that every 6-entry run of
/// a local row-major row lands in one contiguous column segment).
fn scatter_upper<S: SqrtScalar>(
    offs: &[usize],
    ls: &LocalSystem<S>,
    h: &mut Mat<S>,
    b: &mut Mat<S>,
) {
    let bs = b.col_as_slice_mut(0);
    for (a, &oa) in offs.iter().enumerate() {
        for i in 0..POSE_DIM {
            bs[oa + i] += ls.b[POSE_DIM * a + i];
        }
    }
    for (a, &oa) in offs.iter().enumerate() {
        for i in 0..POSE_DIM {
            let row = &ls.h[(POSE_DIM * a + i) * ls.ld..];
            // walk slots 0..=a in runs of consecutive global offsets (one contiguous add each)
            let mut c = 0;
            while c <= a {
                let start = c;
                while c < a && offs[c + 1] == offs[c] + POSE_DIM {
                    c += 1;
                }
                let len = POSE_DIM * (c - start) + if c == a { i + 1 } else { POSE_DIM };
                let src = &row[POSE_DIM * start..POSE_DIM * start + len];
                let o0 = offs[start];
                if offs[c] <= oa {
                    // H[oa+i, o0+j] lower ⇔ upper entry (o0+j, oa+i): column oa+i, rows o0+j
                    let dst = &mut h.col_as_slice_mut(oa + i)[o0..o0 + len];
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += *s;
                    }
                } else {
                    // slots above oa: H[oa+i, o0+j] is itself an upper entry
                    for (j, s) in src.iter().enumerate() {
                        let g = o0 + j;
                        if g <= oa + i {
                            h[(g, oa + i)] += *s;
                        } else {
                            h[(oa + i, g)] += *s;
                        }
                    }
                }
                c += 1;
            }
        }
    }
}

fn check_offsets(
    what: &'static str,
    offs: &[usize],
    width: usize,
    n: usize,
) -> Result<(), SmootherError> {
    for &o in offs {
        if o + width > n {
            return Err(SmootherError::ColumnsOutOfRange {
                what,
                offset: o,
                end: o + width,
                n,
            });
        }
    }
    Ok(())
}

/// Sums one chunk of blocks into its accumulator (zeroed first; sized on first use).
fn accumulate_chunk<S: SqrtScalar, B: RcsBlock<S>>(ch: &mut Chunk<S>, blocks: &[B], n: usize) {
    if ch.h.nrows() != n {
        crate::util::resize_zeroed(&mut ch.h, n, n);
        crate::util::resize_zeroed(&mut ch.b, n, 1);
    } else {
        for c in 0..n {
            ch.h.col_as_slice_mut(c)[..=c].fill(zero());
        }
        ch.b.fill(zero());
    }
    ch.err = None;
    for blk in blocks {
        if let Err(e) = blk.local_system(&mut ch.local) {
            ch.err = Some(e);
            return;
        }
        scatter_upper(blk.pose_offsets(), &ch.local, &mut ch.h, &mut ch.b);
    }
}

/// Accumulates the RCS of all `blocks` into `out` (replacing it; `n` columns).
///
/// `par = Par::Seq` runs on the caller thread; `Par::Rayon(t)` runs the [`RCS_CHUNKS`] fixed
/// chunks as rayon tasks (about `t` at a time) on the current pool. The chunking and the
/// pairwise combination tree do not depend on `par`, so the result is **bit-identical** for
/// every `par` (see the module docs). No allocation once `ws` and `out` are warm at this `n`
/// (with `Par::Seq`; rayon's scheduler may allocate internally).
pub fn accumulate<S: SqrtScalar, B: RcsBlock<S>>(
    blocks: &[B],
    n: usize,
    ws: &mut RcsWorkspace<S>,
    out: &mut Rcs<S>,
    par: Par,
) -> Result<(), SmootherError> {
    for blk in blocks {
        check_offsets("RCS accumulation", blk.pose_offsets(), POSE_DIM, n)?;
    }
    let k = RCS_CHUNKS.min(blocks.len()).max(1);
    // never shrink: a varying block count must not re-allocate the accumulators
    while ws.chunks.len() < k {
        ws.chunks.push(Chunk {
            local: LocalSystem::default(),
            err: None,
            h: Mat::zeros(0, 0),
            b: Mat::zeros(0, 1),
        });
    }
    let len = blocks.len();
    let chunks = &mut ws.chunks[..k];
    match par {
        Par::Seq => {
            for (ci, ch) in chunks.iter_mut().enumerate() {
                accumulate_chunk(ch, &blocks[ci * len / k..(ci + 1) * len / k], n);
            }
        }
        Par::Rayon(t) => {
            use rayon::prelude::*;
            let per_task = k.div_ceil(t.get().min(k));
            chunks
                .par_iter_mut()
                .with_min_len(per_task)
                .enumerate()
                .for_each(|(ci, ch)| {
                    accumulate_chunk(ch, &blocks[ci * len / k..(ci + 1) * len / k], n)
                });
        }
    }
    for ch in chunks.iter_mut() {
        if let Some(e) = ch.err.take() {
            return Err(e);
        }
    }
    // fixed pairwise tree: (0,1),(2,3),… then (0,2),(4,6),… then (0,4),…
    let mut stride = 1;
    while stride < k {
        let mut i = 0;
        while i + stride < k {
            let (lo, hi) = ws.chunks.split_at_mut(i + stride);
            let (dst, src) = (&mut lo[i], &hi[0]);
            for c in 0..n {
                let (d, s) = (
                    &mut dst.h.col_as_slice_mut(c)[..=c],
                    &src.h.col_as_slice(c)[..=c],
                );
                for (x, y) in d.iter_mut().zip(s) {
                    *x += *y;
                }
            }
            for (x, y) in dst
                .b
                .col_as_slice_mut(0)
                .iter_mut()
                .zip(src.b.col_as_slice(0))
            {
                *x += *y;
            }
            i += 2 * stride;
        }
        stride *= 2;
    }
    if out.h.nrows() != n {
        crate::util::resize_zeroed(&mut out.h, n, n);
        crate::util::resize_zeroed(&mut out.b, n, 1);
    }
    if blocks.is_empty() {
        out.h.fill(zero());
        out.b.fill(zero());
    } else {
        let acc = &ws.chunks[0];
        // the accumulator's strict lower triangle is never written (zero): its transpose is H's
        // lower triangle
        out.h.copy_from(acc.h.transpose());
        out.b.copy_from(&acc.b);
    }
    Ok(())
}

impl<S: SqrtScalar> Rcs<S> {
    /// A zero system of `n` columns.
    pub fn zeros(n: usize) -> Self {
        Self {
            h: Mat::zeros(n, n),
            b: Mat::zeros(n, 1),
        }
    }

    /// Number of columns.
    pub fn n(&self) -> usize {
        self.h.nrows()
    }

    /// The undamped model cost decrease `−(bᵀδx + ½δxᵀHδx)` of increment `dx`, in f64 (the
    /// lower triangle read). With the blocks' [`eliminated_decrease`] this is the whole
    /// system's model decrease.
    ///
    /// [`eliminated_decrease`]: crate::linearization::LandmarkLinearization::eliminated_decrease
    pub fn model_decrease(&self, dx: &[S]) -> f64 {
        let n = self.n();
        debug_assert_eq!(dx.len(), n);
        let mut quad = 0.0;
        let mut lin = 0.0;
        for c in 0..n {
            let col = &self.h.col_as_slice(c)[c..];
            let xc = dx[c].f64();
            // diagonal once, strictly lower twice
            let mut s = 0.5 * col[0].f64() * xc;
            for (k, v) in col[1..].iter().enumerate() {
                s += v.f64() * dx[c + 1 + k].f64();
            }
            quad += xc * s;
            lin += self.b[(c, 0)].f64() * xc;
        }
        -(lin + quad)
    }

    /// Adds a dense `(H, b)` term on the contiguous columns `offset..offset+h.nrows()` (a prior
    /// `H_m`, or an IMU factor already in Hessian form). `h` must be symmetric (lower is read).
    pub fn add_hb(
        &mut self,
        offset: usize,
        h: MatRef<'_, S>,
        b: MatRef<'_, S>,
    ) -> Result<(), SmootherError> {
        let w = h.nrows();
        check_offsets("Rcs::add_hb", &[offset], w, self.n())?;
        for c in 0..w {
            for r in c..w {
                self.h[(offset + r, offset + c)] += h[(r, c)];
            }
            self.b[(offset + c, 0)] += b[(c, 0)];
        }
        Ok(())
    }

    /// Scratch of [`add_jr`](Self::add_jr) for rows over `total_cols` columns (the sum of the
    /// group widths).
    pub fn add_jr_scratch(total_cols: usize) -> StackReq {
        StackReq::all_of(&[
            faer::linalg::temp_mat_scratch::<S>(total_cols, total_cols),
            faer::linalg::temp_mat_scratch::<S>(total_cols, 1),
        ])
    }

    /// Adds residual rows `(J, r)` whose columns are the concatenation of the column groups
    /// `(offset, width)` (e.g. an IMU factor over two 15-dim states, or a square-root prior):
    /// `H += JᵀJ`, `b += Jᵀr` scattered group by group. Scratch:
    /// [`add_jr_scratch`](Self::add_jr_scratch); allocates nothing.
    pub fn add_jr(
        &mut self,
        groups: &[(usize, usize)],
        j: MatRef<'_, S>,
        r: MatRef<'_, S>,
        stack: &mut MemStack,
    ) -> Result<(), SmootherError> {
        let total: usize = groups.iter().map(|g| g.1).sum();
        if total != j.ncols() {
            return Err(SmootherError::Dimension {
                what: "Rcs::add_jr columns",
                expected: total,
                got: j.ncols(),
            });
        }
        if r.nrows() != j.nrows() {
            return Err(SmootherError::Dimension {
                what: "Rcs::add_jr rows",
                expected: j.nrows(),
                got: r.nrows(),
            });
        }
        for g in groups {
            check_offsets("Rcs::add_jr", &[g.0], g.1, self.n())?;
        }
        let (mut lh, stack) = faer::linalg::temp_mat_zeroed::<S, _, _>(total, total, stack);
        let mut lh = lh.as_mat_mut();
        let (mut lb, _) = faer::linalg::temp_mat_zeroed::<S, _, _>(total, 1, stack);
        let mut lb = lb.as_mat_mut();
        normal_equations_into(lh.rb_mut(), lb.rb_mut(), j, r, Par::Seq);
        let mut la = 0;
        for &(oa, wa) in groups {
            for i in 0..wa {
                self.b[(oa + i, 0)] += lb[(la + i, 0)];
            }
            let mut lc = 0;
            for &(oc, wc) in groups {
                for i in 0..wa {
                    for jj in 0..wc {
                        let (li, lj) = (la + i, lc + jj);
                        if li < lj {
                            continue;
                        }
                        let v = lh[(li, lj)];
                        let (gr, gc) = (oa + i, oc + jj);
                        if gr >= gc {
                            self.h[(gr, gc)] += v;
                        } else {
                            self.h[(gc, gr)] += v;
                        }
                    }
                }
                lc += wc;
            }
            la += wa;
        }
        Ok(())
    }
}

/// Reusable buffers of [`solve_damped`].
/// Buffers grow to the largest system seen and are then reused (one nalgebra matrix per
/// size seen, since its Cholesky consumes the matrix): no allocation once warm.
pub struct SolveWorkspace<S: SqrtScalar> {
    faer_a: Mat<S>,
    faer_buf: MemBuffer,
    faer_cap: usize,
    na: Vec<DMatrix<S>>,
}

impl<S: SqrtScalar> Default for SolveWorkspace<S> {
    fn default() -> Self {
        Self {
            faer_a: Mat::zeros(0, 0),
            faer_buf: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            faer_cap: 0,
            na: Vec::new(),
        }
    }
}

/// Which LDLT implementation [`solve_damped_with`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverKind {
    /// By size: nalgebra below [`LDLT_FAER_MIN_COLS`], faer from there on.
    Auto,
    /// nalgebra's Cholesky (LLᵀ; nalgebra has no unpivoted LDLT, and the damped RCS is SPD).
    Nalgebra,
    /// faer's in-place LDLT.
    Faer,
}

/// Solves the LM-damped system `(H + diag(max(λ·H_ii, λ_min))) δx = −b` (Basalt's RCS damping)
/// into `dx`. A non-finite or failed factorization is an error (the caller raises λ).
pub fn solve_damped<S: SqrtScalar>(
    sys: &Rcs<S>,
    lambda: S,
    lambda_min: S,
    ws: &mut SolveWorkspace<S>,
    dx: &mut [S],
) -> Result<(), SmootherError> {
    solve_damped_with(sys, lambda, lambda_min, SolverKind::Auto, ws, dx)
}

/// [`solve_damped`] with an explicit choice of implementation (for the benchmarks).
pub fn solve_damped_with<S: SqrtScalar>(
    sys: &Rcs<S>,
    lambda: S,
    lambda_min: S,
    kind: SolverKind,
    ws: &mut SolveWorkspace<S>,
    dx: &mut [S],
) -> Result<(), SmootherError> {
    let n = sys.n();
    if dx.len() != n {
        return Err(SmootherError::Dimension {
            what: "solve_damped dx",
            expected: n,
            got: dx.len(),
        });
    }
    let damp = |i: usize| {
        let d = sys.h[(i, i)];
        let a = lambda * d;
        sys.h[(i, i)] + if a > lambda_min { a } else { lambda_min }
    };
    let use_faer = match kind {
        SolverKind::Auto => n >= LDLT_FAER_MIN_COLS,
        SolverKind::Nalgebra => false,
        SolverKind::Faer => true,
    };
    if use_faer {
        if ws.faer_a.nrows() != n {
            crate::util::resize_zeroed(&mut ws.faer_a, n, n);
        }
        if ws.faer_cap < n {
            // the solve's scratch is far smaller than the factorization's; with headroom, as
            // the matrix's (`resize_zeroed`)
            let cap = crate::util::with_headroom(n);
            let req = faer::linalg::cholesky::ldlt::factor::cholesky_in_place_scratch::<S>(
                cap,
                Par::Seq,
                Default::default(),
            );
            ws.faer_buf = MemBuffer::new(req);
            ws.faer_cap = cap;
        }
        let mut a = ws.faer_a.as_mut();
        for c in 0..n {
            for r in c..n {
                a[(r, c)] = sys.h[(r, c)];
            }
            a[(c, c)] = damp(c);
        }
        let stack = MemStack::new(&mut ws.faer_buf);
        faer::linalg::cholesky::ldlt::factor::cholesky_in_place(
            a.rb_mut(),
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        )
        .map_err(|_| SmootherError::NonFinite {
            n,
            what: "LDLT failed",
        })?;
        let mut rhs = MatMut::from_column_major_slice_mut(dx, n, 1);
        for i in 0..n {
            rhs[(i, 0)] = -sys.b[(i, 0)];
        }
        let a = ws.faer_a.as_ref();
        faer::linalg::cholesky::ldlt::solve::solve_in_place(
            a,
            a.diagonal(),
            rhs,
            Par::Seq,
            MemStack::new(&mut ws.faer_buf),
        );
    } else {
        let mut m = match ws.na.iter().position(|m| m.nrows() == n) {
            Some(i) => ws.na.swap_remove(i),
            None => DMatrix::<S>::zeros(n, n),
        };
        for c in 0..n {
            for r in c..n {
                m[(r, c)] = sys.h[(r, c)];
            }
            m[(c, c)] = damp(c);
        }
        let chol = nalgebra::Cholesky::new_unchecked(m);
        let l = chol.l_dirty();
        let mut ok = true;
        for i in 0..n {
            ok &= l[(i, i)].finite() && l[(i, i)] > zero();
        }
        if ok {
            let mut rhs = nalgebra::DVectorViewMut::from_slice(dx, n);
            for i in 0..n {
                rhs[i] = -sys.b[(i, 0)];
            }
            chol.solve_mut(&mut rhs);
        }
        ws.na.push(chol.unpack_dirty());
        if !ok {
            return Err(SmootherError::NonFinite {
                n,
                what: "Cholesky failed (not positive definite)",
            });
        }
    }
    if dx.iter().any(|v| !v.finite()) {
        return Err(SmootherError::NonFinite {
            n,
            what: "non-finite increment",
        });
    }
    Ok(())
}

/// Helper for tests and benches: a full symmetric copy of the lower triangle of `h`.
pub fn symmetrize_lower<S: SqrtScalar>(mut h: MatMut<'_, S>) {
    let n = h.nrows();
    for c in 0..n {
        for r in 0..c {
            let v = h[(c, r)];
            h.rb_mut()[(r, c)] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoother_testutil::{gauss, random_block, rel, rng, schur_of};
    use faer::dyn_stack::MemBuffer;
    use nalgebra::DVector;

    /// A window of `np` poses (6 columns each) and `nl` landmarks with 2–8 observations.
    fn problem<S: SqrtScalar>(seed: u64, np: usize, nl: usize) -> Vec<LandmarkBlock<S>> {
        let mut r = rng(seed);
        (0..nl)
            .map(|l| {
                let k = 2 + l % 3.min(np - 1);
                let first = l % (np - k + 1);
                let mut offs: Vec<usize> = (0..k).map(|i| 6 * (first + i)).collect();
                // slot orders other than ascending exercise every scatter path
                if l % 2 == 1 {
                    offs.reverse();
                } else if l % 3 == 0 {
                    offs.swap(0, k - 1);
                }
                random_block::<S>(&mut r, 2 + l % 7, &offs, [1.0, 1.0, 0.5])
            })
            .collect()
    }

    fn factor_all<S: SqrtScalar>(blocks: &mut [LandmarkBlock<S>]) {
        for b in blocks {
            let mut buf = MemBuffer::new(LandmarkBlock::<S>::qr_scratch(b.n_obs()));
            b.qr_in_place(MemStack::new(&mut buf)).unwrap();
        }
    }

    /// RCS solution + back-substitution equals the least-squares solution of the full stacked
    /// system (all pose and landmark columns, plus a prior on the first pose).
    fn rcs_equals_dense<S: SqrtScalar>(tol: f64, kind: SolverKind) {
        let (np, nl) = (5, 12);
        let n = 6 * np;
        let lin = problem::<S>(11, np, nl);
        let mut blocks = lin.clone();
        factor_all(&mut blocks);
        let mut sys = Rcs::zeros(n);
        accumulate(&blocks, n, &mut RcsWorkspace::default(), &mut sys, Par::Seq).unwrap();
        // gauge-fixing prior rows on pose 0, and an "IMU-like" factor between poses 3 and 1
        let mut r = rng(12);
        let jp = Mat::<S>::from_fn(6, 6, |i, j| {
            S::c(if i == j { 10.0 } else { 0.1 * gauss(&mut r) })
        });
        let rp = Mat::<S>::from_fn(6, 1, |_, _| S::c(gauss(&mut r)));
        let ji = Mat::<S>::from_fn(9, 12, |_, _| S::c(gauss(&mut r)));
        let ri = Mat::<S>::from_fn(9, 1, |_, _| S::c(gauss(&mut r)));
        let mut buf = MemBuffer::new(Rcs::<S>::add_jr_scratch(12));
        let stack = MemStack::new(&mut buf);
        sys.add_jr(&[(0, 6)], jp.as_ref(), rp.as_ref(), stack)
            .unwrap();
        sys.add_jr(&[(18, 6), (6, 6)], ji.as_ref(), ri.as_ref(), stack)
            .unwrap();
        let mut dx = vec![S::c(0.0); n];
        solve_damped_with(
            &sys,
            S::c(0.0),
            S::c(0.0),
            kind,
            &mut SolveWorkspace::default(),
            &mut dx,
        )
        .unwrap();
        // dense reference in f64
        let nt = n + 3 * nl;
        let rows: usize = lin.iter().map(|b| 2 * b.n_obs()).sum::<usize>() + 6 + 9;
        let mut a = DMatrix::<f64>::zeros(rows, nt);
        let mut rv = DVector::<f64>::zeros(rows);
        let mut row = 0;
        for (l, b) in lin.iter().enumerate() {
            for i in 0..2 * b.n_obs() {
                let src = b.row(i);
                for (k, &o) in b.pose_offsets().iter().enumerate() {
                    for c in 0..POSE_DIM {
                        a[(row, o + c)] += src[POSE_DIM * k + c].f64();
                    }
                }
                for c in 0..3 {
                    a[(row, n + 3 * l + c)] = src[b.jl_col() + c].f64();
                }
                rv[row] = src[b.r_col()].f64();
                row += 1;
            }
        }
        for i in 0..6 {
            for c in 0..6 {
                a[(row, c)] = jp[(i, c)].f64();
            }
            rv[row] = rp[(i, 0)].f64();
            row += 1;
        }
        for i in 0..9 {
            for c in 0..6 {
                a[(row, 18 + c)] = ji[(i, c)].f64();
                a[(row, 6 + c)] = ji[(i, 6 + c)].f64();
            }
            rv[row] = ri[(i, 0)].f64();
            row += 1;
        }
        let h = a.transpose() * &a;
        let g = a.transpose() * &rv;
        let x = -h.cholesky().expect("full system SPD").solve(&g);
        let e: f64 = (0..n)
            .map(|i| (dx[i].f64() - x[i]).powi(2))
            .sum::<f64>()
            .sqrt()
            / x.rows(0, n).norm();
        assert!(e < tol, "pose increment error {e}");
        for (l, b) in blocks.iter().enumerate() {
            let (dl, _) = b.back_substitute(&dx).unwrap();
            let xl = x.rows(n + 3 * l, 3);
            let e = (0..3)
                .map(|c| (dl[c].f64() - xl[c]).powi(2))
                .sum::<f64>()
                .sqrt()
                / xl.norm().max(1e-3);
            assert!(e < tol * 10.0, "landmark {l} error {e}");
        }
    }

    #[test]
    fn rcs_equals_dense_solve_f64() {
        rcs_equals_dense::<f64>(1e-9, SolverKind::Nalgebra);
        rcs_equals_dense::<f64>(1e-9, SolverKind::Faer);
    }
    #[test]
    fn rcs_equals_dense_solve_f32() {
        rcs_equals_dense::<f32>(2e-3, SolverKind::Nalgebra);
        rcs_equals_dense::<f32>(2e-3, SolverKind::Faer);
    }

    /// The SC accumulation (`--opt sc`) gives the same RCS as the nullspace one.
    #[test]
    fn schur_rcs_equals_nullspace_rcs() {
        let (np, nl) = (6, 20);
        let lin = problem::<f64>(21, np, nl);
        let mut ns = lin.clone();
        factor_all(&mut ns);
        let (mut a, mut b) = (Rcs::zeros(36), Rcs::zeros(36));
        accumulate(&ns, 36, &mut RcsWorkspace::default(), &mut a, Par::Seq).unwrap();
        let sc: Vec<_> = lin.iter().map(|blk| schur_of(blk, 0.0)).collect();
        accumulate(&sc, 36, &mut RcsWorkspace::default(), &mut b, Par::Seq).unwrap();
        symmetrize_lower(a.h.as_mut());
        symmetrize_lower(b.h.as_mut());
        assert!(rel(a.h.as_ref(), b.h.as_ref()) < 1e-10);
        assert!(rel(a.b.as_ref(), b.b.as_ref()) < 1e-10);
        // a linearized block in the nullspace accumulation is a usage error, not a panic
        let mut ws = RcsWorkspace::default();
        assert!(accumulate(&lin, 36, &mut ws, &mut a, Par::Seq).is_err());
        assert!(accumulate(&lin, 36, &mut ws, &mut a, Par::rayon(2)).is_err());
        assert!(accumulate(&ns, 30, &mut ws, &mut a, Par::Seq).is_err());
        // the workspace is still usable after an error
        accumulate(&ns, 36, &mut ws, &mut b, Par::rayon(2)).unwrap();
    }

    /// Same blocks: `Par::Seq` and `Par::Rayon(t)` on rayon pools of 1, 2 and 3 threads give
    /// bit-identical H and b (warm workspaces too).
    fn deterministic<S: SqrtScalar>() {
        let mut blocks = problem::<S>(31, 8, 101);
        factor_all(&mut blocks);
        let mut a = Rcs::zeros(48);
        accumulate(&blocks, 48, &mut RcsWorkspace::default(), &mut a, Par::Seq).unwrap();
        let run = |threads: usize, par: Par| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut sys = Rcs::zeros(48);
                let mut ws = RcsWorkspace::default();
                accumulate(&blocks, 48, &mut ws, &mut sys, par).unwrap();
                // second run on the warm workspace must agree too
                accumulate(&blocks, 48, &mut ws, &mut sys, par).unwrap();
                sys
            })
        };
        for (t, par) in [
            (1, Par::Seq),
            (1, Par::rayon(1)),
            (2, Par::rayon(2)),
            (3, Par::rayon(3)),
            (3, Par::rayon(8)),
        ] {
            let b = run(t, par);
            for c in 0..48 {
                for r in c..48 {
                    assert_eq!(a.h[(r, c)].f64().to_bits(), b.h[(r, c)].f64().to_bits());
                }
                assert_eq!(a.b[(c, 0)].f64().to_bits(), b.b[(c, 0)].f64().to_bits());
            }
        }
    }

    #[test]
    fn deterministic_reduction_f64() {
        deterministic::<f64>();
    }
    #[test]
    fn deterministic_reduction_f32() {
        deterministic::<f32>();
    }

    #[test]
    fn damping_and_non_finite() {
        let mut sys = Rcs::<f64>::zeros(3);
        sys.h[(0, 0)] = 4.0;
        sys.h[(1, 1)] = 0.0;
        sys.h[(2, 2)] = 1.0;
        sys.b[(0, 0)] = 4.0;
        let mut dx = vec![0.0; 3];
        let mut ws = SolveWorkspace::default();
        // H_ii += max(λ H_ii, λ_min): (4 + 2, 0 + 1e-3, 1 + 0.5)
        solve_damped(&sys, 0.5, 1e-3, &mut ws, &mut dx).unwrap();
        assert!((dx[0] + 4.0 / 6.0).abs() < 1e-15 && dx[1] == 0.0 && dx[2] == 0.0);
        // singular and undamped → error; NaN → error (both solvers)
        for kind in [SolverKind::Nalgebra, SolverKind::Faer] {
            assert!(solve_damped_with(&sys, 0.0, 0.0, kind, &mut ws, &mut dx).is_err());
            let mut bad = sys.clone();
            bad.b[(2, 0)] = f64::NAN;
            assert!(solve_damped_with(&bad, 0.5, 1e-3, kind, &mut ws, &mut dx).is_err());
        }
        assert!(solve_damped(&sys, 0.5, 1e-3, &mut ws, &mut [0.0; 2]).is_err());
    }
}
