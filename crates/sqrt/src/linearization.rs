//! The one linearization seam of the smoother (Basalt's `landmark_block.hpp` interface): a
//! landmark's linearized observations, eliminated either by in-place nullspace QR
//! ([`LandmarkBlock`], `--opt ns`) or by a per-landmark Schur complement ([`SchurBlock`],
//! `--opt sc`), behind one trait, so the optimizer and the marginalization never know which one
//! runs.
//!
//! Life cycle per LM linearization: `block_mut().reset(…)` and fill `[Jp | Jl | r]` →
//! [`factor`](LandmarkLinearization::factor) → any number of
//! [`local_system`](crate::rcs::RcsBlock::local_system) (through [`crate::rcs::accumulate`]) and
//! [`back_substitute`](LandmarkLinearization::back_substitute) → (at marginalization)
//! [`write_marg_rows`](LandmarkLinearization::write_marg_rows).

use crate::SqrtScalar;
use crate::landmark::BlockState;
use crate::landmark::{LM_DIM, LandmarkBlock, POSE_DIM};
use crate::rcs::LocalSystem;
use crate::rcs::RcsBlock;
use crate::smoother_error::SmootherError;
use crate::util::{sqrt, zero};
use faer::MatMut;
use faer::dyn_stack::{MemStack, StackReq};
use nalgebra::{Matrix3, Vector3};

/// A landmark's linearization with the landmark eliminated.
pub trait LandmarkLinearization<S: SqrtScalar>: RcsBlock<S> + Default + Send {
    /// The linearized block `[Jp | Jl | r]` (read access, any state).
    fn block(&self) -> &LandmarkBlock<S>;
    /// The block for filling; call [`LandmarkBlock::reset`] first. Filling invalidates a
    /// previous factorization.
    fn block_mut(&mut self) -> &mut LandmarkBlock<S>;
    /// Scratch of [`factor`](Self::factor) for `n_obs` observations.
    fn factor_scratch(n_obs: usize) -> StackReq;
    /// Eliminates the landmark from the filled block (NS: QR; SC: `H_ll` factorization).
    fn factor(&mut self, stack: &mut MemStack) -> Result<(), SmootherError>;
    /// Landmark increment for the global pose increment `dx` and the block's model cost
    /// decrease `E(0) − E_model(δ)` (undamped model).
    fn back_substitute(&self, dx: &[S]) -> Result<(Vector3<S>, S), SmootherError>;
    /// The landmark increment of [`back_substitute`](Self::back_substitute) alone.
    fn landmark_increment(&self, dx: &[S]) -> Result<Vector3<S>, SmootherError>;
    /// The block's model cost decrease at `δx = 0` with the landmark at its optimum (f64), so
    /// that `back_substitute(δx).1 = eliminated_decrease() − (b̃ᵀδx + ½δxᵀH̃δx)` with the
    /// block's RCS part `(H̃, b̃)`: summed over blocks and combined with the accumulated RCS,
    /// the optimizer's model decrease needs no second pass over the blocks.
    fn eliminated_decrease(&self) -> f64;
    /// Number of rows [`write_marg_rows`](Self::write_marg_rows) writes.
    fn n_marg_rows(&self) -> usize;
    /// Writes the rows of the landmark-eliminated system (`Q2ᵀ[Jp | r]` for NS; a square
    /// root of the Schur complement for SC) into the stacked `dst = [J | r]` at rows
    /// `row0..row0 + n_marg_rows()`: pose slot `k`'s 6 columns go to columns
    /// `col_map[k]..col_map[k]+6`, the residual to the last column. Other columns of those rows
    /// are left untouched (the caller zeroes `dst`).
    fn write_marg_rows(
        &self,
        dst: MatMut<'_, S>,
        row0: usize,
        col_map: &[usize],
    ) -> Result<(), SmootherError>;
}

impl<S: SqrtScalar> LandmarkLinearization<S> for LandmarkBlock<S> {
    fn block(&self) -> &LandmarkBlock<S> {
        self
    }
    fn block_mut(&mut self) -> &mut LandmarkBlock<S> {
        self
    }
    fn factor_scratch(n_obs: usize) -> StackReq {
        LandmarkBlock::<S>::qr_scratch(n_obs)
    }
    fn factor(&mut self, stack: &mut MemStack) -> Result<(), SmootherError> {
        self.qr_in_place(stack)
    }
    fn back_substitute(&self, dx: &[S]) -> Result<(Vector3<S>, S), SmootherError> {
        LandmarkBlock::back_substitute(self, dx)
    }
    fn landmark_increment(&self, dx: &[S]) -> Result<Vector3<S>, SmootherError> {
        LandmarkBlock::landmark_increment(self, dx)
    }
    /// `½‖Q1ᵀr‖²`.
    fn eliminated_decrease(&self) -> f64 {
        LandmarkBlock::eliminated_decrease(self)
    }
    fn n_marg_rows(&self) -> usize {
        2 * self.n_obs() - LM_DIM
    }
    fn write_marg_rows(
        &self,
        mut dst: MatMut<'_, S>,
        row0: usize,
        col_map: &[usize],
    ) -> Result<(), SmootherError> {
        if self.state() != BlockState::Factored {
            return Err(SmootherError::WrongState {
                op: "write_marg_rows",
                needed: "Factored",
                actual: if self.state() == BlockState::Damped {
                    "Damped"
                } else {
                    "Linearized"
                },
            });
        }
        let n = self.n_marg_rows();
        check_marg_dst(
            dst.nrows(),
            dst.ncols(),
            row0,
            n,
            col_map,
            self.pose_offsets().len(),
        )?;
        let rc = self.r_col();
        let last = dst.ncols() - 1;
        for i in 0..n {
            let row = self.row(LM_DIM + i);
            for (k, &c0) in col_map.iter().enumerate() {
                for c in 0..POSE_DIM {
                    dst[(row0 + i, c0 + c)] = row[POSE_DIM * k + c];
                }
            }
            dst[(row0 + i, last)] = row[rc];
        }
        Ok(())
    }
}

/// Largest `6k` for which [`SchurBlock::write_marg_rows`] can factor the local Schur
/// complement (its pivot bookkeeping is a fixed-size bit set on the stack).
pub const SCHUR_MARG_MAX_COLS: usize = 1024;

/// `--opt sc`: a landmark eliminated by its Schur complement on the normal equations (Basalt's
/// `ABS_SC`; seed 001 eqs. 14–15 applied to one landmark, `μ` = the landmark, `κ` = its poses).
///
/// The caller fills the owned [`LandmarkBlock`] through
/// [`block_mut`](LandmarkLinearization::block_mut) (which stays linearized: `[Jp | Jl | r]` is
/// kept for the model cost); [`factor`](LandmarkLinearization::factor) computes
/// `H_ll = JlᵀJl`, `H_lp = JlᵀJp`, `b_l = Jlᵀr` and the local Schur complement
/// `H̃ = JpᵀJp − H_pl H_ll⁻¹ H_lp`, `b̃ = Jpᵀr − H_pl H_ll⁻¹ b_l` into owned buffers that are
/// reused across calls (no allocation once warm).
#[derive(Clone, Debug)]
pub struct SchurBlock<S: SqrtScalar> {
    block: LandmarkBlock<S>,
    factored: bool,
    /// `(H_ll + λI)⁻¹` (from a 3×3 Cholesky).
    h_ll_inv: Matrix3<S>,
    b_l: Vector3<S>,
    /// `H_lp`, 3 rows of `p` (row-major).
    h_lp: Vec<S>,
    /// `W = H_ll⁻¹ H_lp`, 3 rows of `p`.
    w: Vec<S>,
    /// Lower triangle of `H̃`, row-major with the block's row stride.
    h: Vec<S>,
    /// `b̃` (stride entries: the Gram kernel stores whole vectors).
    b: Vec<S>,
    /// `diag(JpᵀJp)` before the Schur update (the pivot threshold's scale).
    d0: Vec<S>,
}

impl<S: SqrtScalar> Default for SchurBlock<S> {
    fn default() -> Self {
        Self {
            block: LandmarkBlock::default(),
            factored: false,
            h_ll_inv: Matrix3::zeros(),
            b_l: Vector3::zeros(),
            h_lp: Vec::new(),
            w: Vec::new(),
            h: Vec::new(),
            b: Vec::new(),
            d0: Vec::new(),
        }
    }
}

impl<S: SqrtScalar> SchurBlock<S> {
    fn require_factored(&self, op: &'static str) -> Result<(), SmootherError> {
        if self.factored {
            Ok(())
        } else {
            Err(SmootherError::WrongState {
                op,
                needed: "Factored (SC)",
                actual: "Linearized",
            })
        }
    }

    /// [`factor`](LandmarkLinearization::factor) with landmark damping: `H_ll + λI` (seed 001
    /// §3.1.4; Basalt skips it). [`back_substitute`](LandmarkLinearization::back_substitute)
    /// still reports the undamped model cost decrease.
    pub fn factor_damped(&mut self, lambda_l: S) -> Result<(), SmootherError> {
        self.factored = false;
        let blk = &self.block;
        if blk.state() != BlockState::Linearized {
            return Err(SmootherError::WrongState {
                op: "SchurBlock::factor",
                needed: "Linearized",
                actual: "factored",
            });
        }
        let (m, p, st) = (2 * blk.n_obs(), blk.n_pose_cols(), blk.stride());
        let (jl, rc) = (blk.jl_col(), blk.r_col());
        let data = blk.data();
        if self.h.len() < p * st {
            self.h.resize(p * st, zero());
        }
        if self.b.len() < st {
            self.b.resize(st, zero());
        }
        self.h_lp.clear();
        self.h_lp.resize(LM_DIM * p, zero());
        self.w.clear();
        self.w.resize(LM_DIM * p, zero());
        // H_pp (lower) and b_p by the SIMD Gram kernel on the linearized rows
        crate::kernels::gram_rows(&data[..m * st], m, st, p, rc, &mut self.h, &mut self.b);
        let mut h_ll = Matrix3::<S>::zeros();
        let mut b_l = Vector3::<S>::zeros();
        for row in data[..m * st].chunks_exact(st) {
            let l = [row[jl], row[jl + 1], row[jl + 2]];
            for a in 0..LM_DIM {
                b_l[a] += l[a] * row[rc];
                for c in 0..=a {
                    h_ll[(a, c)] += l[a] * l[c];
                }
                let dst = &mut self.h_lp[a * p..(a + 1) * p];
                for (d, &x) in dst.iter_mut().zip(&row[..p]) {
                    *d += l[a] * x;
                }
            }
        }
        for a in 0..LM_DIM {
            h_ll[(a, a)] += lambda_l;
            for c in a + 1..LM_DIM {
                h_ll[(a, c)] = h_ll[(c, a)];
            }
        }
        let singular = || SmootherError::SingularLandmark {
            index: 0,
            value: h_ll.determinant().f64(),
        };
        let chol = nalgebra::Cholesky::new(h_ll).ok_or_else(singular)?;
        let h_ll_inv = chol.inverse();
        if h_ll_inv.iter().any(|v| !v.finite()) {
            return Err(singular());
        }
        // W = H_ll⁻¹ H_lp; b̃ = b_p − H_lpᵀ H_ll⁻¹ b_l; H̃ = H_pp − H_lpᵀ W (lower)
        for a in 0..LM_DIM {
            for c in 0..LM_DIM {
                let f = h_ll_inv[(a, c)];
                let (src, dst) = (&self.h_lp[c * p..(c + 1) * p], &mut self.w[a * p..]);
                for (d, &x) in dst.iter_mut().zip(src) {
                    *d += f * x;
                }
            }
        }
        self.d0.clear();
        self.d0.extend((0..p).map(|i| self.h[i * st + i]));
        let hb = h_ll_inv * b_l;
        let (l0, rest) = self.h_lp.split_at(p);
        let (l1, l2) = rest.split_at(p);
        let (w0, rest) = self.w.split_at(p);
        let (w1, w2) = rest.split_at(p);
        for i in 0..p {
            let (a0, a1, a2) = (l0[i], l1[i], l2[i]);
            self.b[i] -= a0 * hb[0] + a1 * hb[1] + a2 * hb[2];
            let row = &mut self.h[i * st..i * st + i + 1];
            for (j, d) in row.iter_mut().enumerate() {
                *d -= a0 * w0[j] + a1 * w1[j] + a2 * w2[j];
            }
        }
        self.h_ll_inv = h_ll_inv;
        self.b_l = b_l;
        self.factored = true;
        Ok(())
    }

    /// `H̃[i, j]` of the local Schur complement (valid after factoring).
    fn h_tilde(&self, i: usize, j: usize) -> S {
        let st = self.block.stride();
        if j <= i {
            self.h[i * st + j]
        } else {
            self.h[j * st + i]
        }
    }
}

impl<S: SqrtScalar> RcsBlock<S> for SchurBlock<S> {
    fn pose_offsets(&self) -> &[usize] {
        self.block.pose_offsets()
    }
    /// Copies the factored `H̃` (lower, `ld = 6k`) and `b̃`.
    fn local_system(&self, out: &mut LocalSystem<S>) -> Result<(), SmootherError> {
        self.require_factored("RCS accumulation")?;
        let (p, st) = (self.block.n_pose_cols(), self.block.stride());
        if out.h.len() < p * p {
            out.h.resize(p * p, zero());
        }
        if out.b.len() < p {
            out.b.resize(p, zero());
        }
        out.ld = p;
        for i in 0..p {
            out.h[i * p..i * p + i + 1].copy_from_slice(&self.h[i * st..i * st + i + 1]);
        }
        out.b[..p].copy_from_slice(&self.b[..p]);
        Ok(())
    }
}

impl<S: SqrtScalar> LandmarkLinearization<S> for SchurBlock<S> {
    fn block(&self) -> &LandmarkBlock<S> {
        &self.block
    }
    fn block_mut(&mut self) -> &mut LandmarkBlock<S> {
        self.factored = false;
        &mut self.block
    }
    fn factor_scratch(_n_obs: usize) -> StackReq {
        StackReq::EMPTY
    }
    /// Undamped [`factor_damped`](SchurBlock::factor_damped). A landmark whose `H_ll` is not
    /// numerically positive definite is a [`SmootherError::SingularLandmark`] here (the NS block
    /// reports it only at back-substitution).
    fn factor(&mut self, _stack: &mut MemStack) -> Result<(), SmootherError> {
        self.factor_damped(zero())
    }
    /// `δl = −H_ll⁻¹(b_l + H_lp δx)` (seed 001 §3.1.4) and `−(Jδ)ᵀ(r + ½Jδ)` over the block's
    /// observation rows.
    fn landmark_increment(&self, dx: &[S]) -> Result<Vector3<S>, SmootherError> {
        self.require_factored("landmark_increment")?;
        let blk = &self.block;
        let offs = blk.pose_offsets();
        for &o in offs {
            if o + POSE_DIM > dx.len() {
                return Err(SmootherError::ColumnsOutOfRange {
                    what: "landmark_increment",
                    offset: o,
                    end: o + POSE_DIM,
                    n: dx.len(),
                });
            }
        }
        let p = blk.n_pose_cols();
        let mut rhs = self.b_l;
        for a in 0..LM_DIM {
            let row = &self.h_lp[a * p..(a + 1) * p];
            for (k, &o) in offs.iter().enumerate() {
                for c in 0..POSE_DIM {
                    rhs[a] += row[POSE_DIM * k + c] * dx[o + c];
                }
            }
        }
        let dl = -(self.h_ll_inv * rhs);
        if let Some(i) = (0..LM_DIM).find(|&i| !dl[i].finite()) {
            return Err(SmootherError::SingularLandmark {
                index: i,
                value: self.h_ll_inv[(i, i)].f64(),
            });
        }
        Ok(dl)
    }
    /// `½ b_lᵀ H_ll⁻¹ b_l` (`b_l = Jlᵀr`).
    fn eliminated_decrease(&self) -> f64 {
        let mut e = 0.0;
        for i in 0..LM_DIM {
            for j in 0..LM_DIM {
                e += self.b_l[i].f64() * self.h_ll_inv[(i, j)].f64() * self.b_l[j].f64();
            }
        }
        0.5 * e
    }
    fn back_substitute(&self, dx: &[S]) -> Result<(Vector3<S>, S), SmootherError> {
        let dl = self.landmark_increment(dx)?;
        let blk = &self.block;
        let offs = blk.pose_offsets();
        let gather = |row: &[S]| {
            let mut s = zero::<S>();
            for (k, &o) in offs.iter().enumerate() {
                for c in 0..POSE_DIM {
                    s += row[POSE_DIM * k + c] * dx[o + c];
                }
            }
            s
        };
        let (jl, rc) = (blk.jl_col(), blk.r_col());
        let mut dec = zero::<S>();
        for i in 0..2 * blk.n_obs() {
            let row = blk.row(i);
            let q = gather(row) + row[jl] * dl[0] + row[jl + 1] * dl[1] + row[jl + 2] * dl[2];
            dec -= q * (row[rc] + S::c(0.5) * q);
        }
        Ok((dl, dec))
    }
    /// `6k` rows.
    fn n_marg_rows(&self) -> usize {
        self.block.n_pose_cols()
    }
    /// A square root of the local Schur complement (seed 001 §4.3.1: `R̃ = D^½ Lᵀ` from an
    /// LDLT of `H̃`), written in place into `dst`: a diagonally pivoted outer-product Cholesky
    /// `H̃ = Σ_q ρ_q ρ_qᵀ` whose row `ρ_q` for pivot `q` is stored in row `row0 + q` (the row
    /// order of a square root is free), with `Rᵀr_m = b̃` by forward substitution on the
    /// residual column. A column whose pivot is `≤ √eps · (JpᵀJp)_qq` (its remaining norm
    /// below `eps^¼` of its original norm: the Schur complement carries the rounding of the
    /// normal equations, `eps·κ(H_ll)·(JpᵀJp)_qq`) is never pivoted, and its row is zero
    /// (rank-deficient `H̃`: a landmark block has rank ≤ `2·n_obs − 3`).
    fn write_marg_rows(
        &self,
        mut dst: MatMut<'_, S>,
        row0: usize,
        col_map: &[usize],
    ) -> Result<(), SmootherError> {
        self.require_factored("write_marg_rows")?;
        let p = self.block.n_pose_cols();
        let offs = self.block.pose_offsets();
        check_marg_dst(dst.nrows(), dst.ncols(), row0, p, col_map, offs.len())?;
        if p > SCHUR_MARG_MAX_COLS {
            return Err(SmootherError::Dimension {
                what: "SchurBlock::write_marg_rows pose columns (max)",
                expected: SCHUR_MARG_MAX_COLS,
                got: p,
            });
        }
        let last = dst.ncols() - 1;
        let col = |j: usize| col_map[j / POSE_DIM] + j % POSE_DIM;
        for i in 0..p {
            for j in 0..p {
                dst[(row0 + i, col(j))] = self.h_tilde(i, j);
            }
            dst[(row0 + i, last)] = self.b[i];
        }
        let tau = sqrt(S::EPSILON);
        let mut done = [0u64; SCHUR_MARG_MAX_COLS / 64];
        let is_done = |done: &[u64], i: usize| done[i / 64] >> (i % 64) & 1 == 1;
        for _ in 0..p {
            let mut q = usize::MAX;
            let mut d = zero::<S>();
            for i in (0..p).filter(|&i| !is_done(&done, i)) {
                let a = dst[(row0 + i, col(i))];
                if a.finite() && a > tau * self.d0[i] && a > zero() && (q == usize::MAX || a > d) {
                    (q, d) = (i, a);
                }
            }
            if q == usize::MAX {
                break;
            }
            done[q / 64] |= 1 << (q % 64);
            let s = sqrt(d);
            let inv = S::c(1.0) / s;
            for j in 0..p {
                if j == q {
                    dst[(row0 + q, col(j))] = s;
                } else if !is_done(&done, j) {
                    dst[(row0 + q, col(j))] *= inv;
                }
            }
            let rq = dst[(row0 + q, last)] * inv;
            dst[(row0 + q, last)] = rq;
            for i in (0..p).filter(|&i| !is_done(&done, i)) {
                let li = dst[(row0 + q, col(i))];
                dst[(row0 + i, last)] -= li * rq;
                dst[(row0 + i, col(q))] = zero();
                for j in (0..p).filter(|&j| !is_done(&done, j)) {
                    let v = li * dst[(row0 + q, col(j))];
                    dst[(row0 + i, col(j))] -= v;
                }
            }
        }
        for i in (0..p).filter(|&i| !is_done(&done, i)) {
            for j in 0..p {
                dst[(row0 + i, col(j))] = zero();
            }
            dst[(row0 + i, last)] = zero();
        }
        Ok(())
    }
}

/// Checks that `n` rows at `row0` and the mapped pose columns fit into an `m × w` stack.
pub(crate) fn check_marg_dst(
    m: usize,
    w: usize,
    row0: usize,
    n: usize,
    col_map: &[usize],
    n_slots: usize,
) -> Result<(), SmootherError> {
    if col_map.len() != n_slots {
        return Err(SmootherError::Dimension {
            what: "write_marg_rows column map",
            expected: n_slots,
            got: col_map.len(),
        });
    }
    if row0 + n > m {
        return Err(SmootherError::Dimension {
            what: "write_marg_rows rows",
            expected: row0 + n,
            got: m,
        });
    }
    for &c in col_map {
        if c + POSE_DIM + 1 > w {
            return Err(SmootherError::ColumnsOutOfRange {
                what: "write_marg_rows",
                offset: c,
                end: c + POSE_DIM,
                n: w.saturating_sub(1),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rcs::{Rcs, RcsWorkspace, accumulate, symmetrize_lower};
    use crate::smoother_testutil::{gauss, random_block, rel, rng, stereo_window};
    use faer::dyn_stack::MemBuffer;
    use faer::{Mat, Par};

    const NP: usize = 8;
    const N: usize = 6 * NP;

    /// Fills `blocks` from the linearized templates through the trait and factors them.
    fn linearize<S: SqrtScalar, L: LandmarkLinearization<S>>(
        tmpl: &[LandmarkBlock<S>],
        blocks: &mut Vec<L>,
    ) {
        blocks.resize_with(tmpl.len(), L::default);
        for (b, t) in blocks.iter_mut().zip(tmpl) {
            let bm = b.block_mut();
            bm.reset(t.n_obs(), t.pose_offsets()).unwrap();
            for i in 0..t.n_rows() {
                bm.row_mut(i).copy_from_slice(t.row(i));
            }
            let mut buf = MemBuffer::new(L::factor_scratch(t.n_obs()));
            b.factor(MemStack::new(&mut buf)).unwrap();
        }
    }

    struct Outcome<S: SqrtScalar> {
        rcs: Rcs<S>,
        cost: f64,
        back: Vec<(Vector3<S>, S)>,
    }

    fn run<S: SqrtScalar, L: LandmarkLinearization<S>>(
        tmpl: &[LandmarkBlock<S>],
        dx: &[S],
    ) -> Outcome<S> {
        let mut blocks = Vec::<L>::new();
        linearize(tmpl, &mut blocks);
        let mut rcs = Rcs::zeros(N);
        accumulate(&blocks, N, &mut RcsWorkspace::default(), &mut rcs, Par::Seq).unwrap();
        symmetrize_lower(rcs.h.as_mut());
        let cost = blocks.iter().map(|b| b.block().cost().f64()).sum();
        let back = blocks
            .iter()
            .map(|b| b.back_substitute(dx).unwrap())
            .collect();
        Outcome { rcs, cost, back }
    }

    /// NS and SC behind the trait: same RCS `H`, `b`, cost, `δl` and model cost decrease on
    /// stereo-like blocks sharing pose columns (Basalt's test_linearization identities).
    fn ns_equals_sc<S: SqrtScalar>(tol: f64, seed: u64) {
        let tmpl = stereo_window::<S>(seed, NP, 30);
        let mut r = rng(seed + 100);
        let dx: Vec<S> = (0..N).map(|_| S::c(0.1 * gauss(&mut r))).collect();
        let ns = run::<S, LandmarkBlock<S>>(&tmpl, &dx);
        let sc = run::<S, SchurBlock<S>>(&tmpl, &dx);
        let eh = rel(ns.rcs.h.as_ref(), sc.rcs.h.as_ref());
        let eb = rel(ns.rcs.b.as_ref(), sc.rcs.b.as_ref());
        assert!(eh < tol && eb < tol, "{}: H {eh:e} b {eb:e}", S::NAME);
        assert!((ns.cost - sc.cost).abs() <= tol * sc.cost);
        for (l, ((dn, cn), (ds, cs))) in ns.back.iter().zip(&sc.back).enumerate() {
            let e = (dn - ds).norm().f64() / ds.norm().f64().max(1e-12);
            assert!(e < 10.0 * tol, "{} δl {l}: {e:e}", S::NAME);
            let scale = cs.f64().abs().max(tmpl[l].cost().f64());
            let e = (cn.f64() - cs.f64()).abs() / scale;
            assert!(e < 10.0 * tol, "{} model cost {l}: {e:e}", S::NAME);
        }
    }

    #[test]
    fn ns_equals_sc_through_the_trait_f64() {
        ns_equals_sc::<f64>(1e-8, 1);
    }
    #[test]
    fn ns_equals_sc_through_the_trait_f32() {
        ns_equals_sc::<f32>(3e-3, 2);
    }

    /// Writes every block's marginalization rows into one stacked `[J | r]` with the pose
    /// columns permuted by `col_of_pose`.
    fn marg_stack<S: SqrtScalar, L: LandmarkLinearization<S>>(
        blocks: &[L],
        col_of_pose: &[usize],
    ) -> Mat<S> {
        let rows: usize = blocks.iter().map(|b| b.n_marg_rows()).sum();
        let mut a = Mat::<S>::zeros(rows, N + 1);
        let mut row0 = 0;
        for b in blocks {
            let map: Vec<usize> = b
                .block()
                .pose_offsets()
                .iter()
                .map(|o| col_of_pose[o / POSE_DIM])
                .collect();
            b.write_marg_rows(a.as_mut(), row0, &map).unwrap();
            row0 += b.n_marg_rows();
        }
        a
    }

    fn gram(a: &Mat<impl SqrtScalar>) -> (Mat<f64>, Mat<f64>) {
        let a64 = Mat::<f64>::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)].f64());
        let j = a64.as_ref().get(.., ..N);
        let r = a64.as_ref().get(.., N..);
        (j.transpose() * j, j.transpose() * r)
    }

    /// NS rows `Q2ᵀ[Jp | r]` and SC rows (pivoted Cholesky of `H̃`) have the same `JᵀJ` and
    /// `Jᵀr`; SC writes `6k` rows of which the rank-deficient part is zero.
    fn marg_rows_agree<S: SqrtScalar>(tol: f64, seed: u64) {
        let tmpl = stereo_window::<S>(seed, NP, 25);
        let (mut ns, mut sc) = (Vec::<LandmarkBlock<S>>::new(), Vec::<SchurBlock<S>>::new());
        linearize(&tmpl, &mut ns);
        linearize(&tmpl, &mut sc);
        // kept poses in reverse order in the stack
        let col_of_pose: Vec<usize> = (0..NP).map(|p| 6 * (NP - 1 - p)).collect();
        let (an, asc) = (marg_stack(&ns, &col_of_pose), marg_stack(&sc, &col_of_pose));
        let ((hn, bn), (hs, bs)) = (gram(&an), gram(&asc));
        let (eh, eb) = (rel(hs.as_ref(), hn.as_ref()), rel(bs.as_ref(), bn.as_ref()));
        assert!(eh < tol && eb < tol, "{}: JᵀJ {eh:e} Jᵀr {eb:e}", S::NAME);
        // per block: non-zero SC rows ≤ rank bound 2·n_obs − 3; minimal blocks have exactly one
        let mut row0 = 0;
        for b in &sc {
            let p = b.n_marg_rows();
            assert_eq!(p, b.block().n_pose_cols());
            let nz = (row0..row0 + p)
                .filter(|&i| (0..=N).any(|c| asc[(i, c)] != S::c(0.0)))
                .count();
            assert!(nz <= 2 * b.block().n_obs() - LM_DIM, "{nz} rows");
            if b.block().n_obs() == 2 {
                assert_eq!(nz, 1);
            }
            row0 += p;
        }
    }

    #[test]
    fn marg_rows_agree_f64() {
        marg_rows_agree::<f64>(1e-8, 3);
    }
    #[test]
    fn marg_rows_agree_f32() {
        // SC forms H̃ from the normal equations (condition squared, seed 001 §4): Jᵀr of the
        // two f32 square roots differ by a few 1e-3 on these weak inverse-distance landmarks
        marg_rows_agree::<f32>(1e-2, 4);
    }

    /// Seq vs rayon accumulation of both block kinds: bit-identical.
    fn seq_vs_rayon<S: SqrtScalar, L: LandmarkLinearization<S>>() {
        let tmpl = stereo_window::<S>(5, NP, 41);
        let mut blocks = Vec::<L>::new();
        linearize(&tmpl, &mut blocks);
        let (mut a, mut b) = (Rcs::zeros(N), Rcs::zeros(N));
        let mut ws = RcsWorkspace::default();
        accumulate(&blocks, N, &mut ws, &mut a, Par::Seq).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| accumulate(&blocks, N, &mut ws, &mut b, Par::rayon(2)).unwrap());
        for c in 0..N {
            for r in c..N {
                assert_eq!(a.h[(r, c)].f64().to_bits(), b.h[(r, c)].f64().to_bits());
            }
            assert_eq!(a.b[(c, 0)].f64().to_bits(), b.b[(c, 0)].f64().to_bits());
        }
    }

    #[test]
    fn seq_vs_rayon_bit_identical() {
        seq_vs_rayon::<f64, LandmarkBlock<f64>>();
        seq_vs_rayon::<f64, SchurBlock<f64>>();
        seq_vs_rayon::<f32, LandmarkBlock<f32>>();
        seq_vs_rayon::<f32, SchurBlock<f32>>();
    }

    #[test]
    fn usage_errors() {
        let mut r = rng(9);
        let t = random_block::<f64>(&mut r, 4, &[0, 6], [1.0; 3]);
        let mut sc = SchurBlock::<f64>::default();
        sc.block_mut().clone_from(&t);
        let mut a = Mat::<f64>::zeros(12, 13);
        assert!(sc.back_substitute(&[0.0; 12]).is_err());
        assert!(sc.write_marg_rows(a.as_mut(), 0, &[0, 6]).is_err());
        sc.factor(MemStack::new(&mut [])).unwrap();
        assert!(sc.write_marg_rows(a.as_mut(), 0, &[0]).is_err());
        assert!(sc.write_marg_rows(a.as_mut(), 1, &[0, 6]).is_err());
        sc.write_marg_rows(a.as_mut(), 0, &[0, 6]).unwrap();
        // refilling invalidates the factorization
        let _ = sc.block_mut();
        assert!(sc.back_substitute(&[0.0; 12]).is_err());
        // a zero landmark Jacobian: SC fails at factor
        let mut z = SchurBlock::<f64>::default();
        z.block_mut().reset(2, &[0]).unwrap();
        assert!(matches!(
            z.factor(MemStack::new(&mut [])),
            Err(SmootherError::SingularLandmark { .. })
        ));
        // NS: marginalization rows need an undamped factored block
        let mut ns = t.clone();
        assert!(ns.write_marg_rows(a.as_mut(), 0, &[0, 6]).is_err());
        let mut buf = MemBuffer::new(LandmarkBlock::<f64>::qr_scratch(4));
        ns.qr_in_place(MemStack::new(&mut buf)).unwrap();
        ns.damp(1.0).unwrap();
        assert!(ns.write_marg_rows(a.as_mut(), 0, &[0, 6]).is_err());
    }
}
