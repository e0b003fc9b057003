//! The one linearization seam of the smoother (Basalt's `landmark_block.hpp` interface): a
//! landmark's linearized observations, eliminated either by in-place nullspace QR
//! ([`LandmarkBlock`], `--opt ns`) or by a per-landmark Schur complement (`--opt sc`), behind
//! one trait, so the optimizer and the marginalization never know which one runs.
//!
//! Life cycle per LM linearization: `block_mut().reset(…)` and fill `[Jp | Jl | r]` →
//! [`factor`](LandmarkLinearization::factor) → any number of
//! [`local_system`](crate::rcs::RcsBlock::local_system) (through [`crate::rcs::accumulate`]) and
//! [`back_substitute`](LandmarkLinearization::back_substitute) → (at marginalization)
//! [`write_marg_rows`](LandmarkLinearization::write_marg_rows).

use crate::SqrtScalar;
use crate::landmark::{LM_DIM, LandmarkBlock, POSE_DIM};
use crate::rcs::RcsBlock;
use crate::smoother_error::SmootherError;
use faer::MatMut;
use faer::dyn_stack::{MemStack, StackReq};
use nalgebra::Vector3;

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
    fn n_marg_rows(&self) -> usize {
        2 * self.n_obs() - LM_DIM
    }
    fn write_marg_rows(
        &self,
        mut dst: MatMut<'_, S>,
        row0: usize,
        col_map: &[usize],
    ) -> Result<(), SmootherError> {
        let n = self.n_marg_rows();
        check_marg_dst(dst.nrows(), dst.ncols(), row0, n, col_map, self.pose_offsets().len())?;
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
