//! Filter-side square-root kernels (seed 000 §II–§III).
//!
//! Convention (seed 000, sqrtVINS): the covariance is `P = UᵀU` with `U` upper triangular, state
//! ordered IMU | calibration | clones (newest first) | SLAM features. Measurements are passed
//! **whitened** (`R^{-1/2} H`, `R^{-1/2} r`, unit noise), which is how every kernel below reads
//! them.
//!
//! - [`qr`]: the one structured Householder kernel ([`qr::staircase_qr_in_place`]) that every
//!   triangularization here uses, and the permuted QR of Lemma 1 ([`qr::pqr`], [`qr::pqr_apply`]).
//! - [`propagate`]: QR propagation (eq. 8), the propagation-with-cloning stack (eq. 18), and state
//!   marginalization by column removal (eq. 19).
//! - [`update`]: the SRF update by P-QR (Lemma 2, eqs. 9–11) and by LLT (sqrtVINS), `H Uᵀ` from the
//!   triangular structure and the Mahalanobis distance (eq. 28), cond(F) diagnostics.
//! - [`slam`]: SLAM feature initialization into `U` (eqs. 24–27).
//! - Baselines: [`ekf`] (Joseph update, propagation, cloning, augmentation), [`sequential`]
//!   (Potter and Carlson scalar updates), [`srif`] (square-root information filter).

pub mod ekf;
pub mod propagate;
pub mod qr;
pub mod sequential;
pub mod slam;
pub mod srif;
pub mod update;

#[cfg(test)]
mod tests;

pub use propagate::{
    CloneSource, CloneSpec, marginalize_in_place, marginalize_scratch, propagate_clone_marginalize,
    propagate_in_place, propagate_qr, propagate_scratch, propagate_stack, propagate_stack_into,
};
pub use qr::{Pqr, pqr, pqr_apply, staircase_qr_in_place, staircase_qr_scratch};
pub use slam::{SlamInit, slam_initialize, slam_initialize_in_place, slam_initialize_scratch};
pub use srif::{
    KeepPose, srif_append_feature, srif_covariance_of, srif_marginalize, srif_propagate,
    srif_update,
};
pub use update::{
    UpdateInfo, cond_diag, cond_exact, hut, hut_into, mahalanobis, mahalanobis_in_place,
    mahalanobis_scratch, srf_update_llt, srf_update_llt_in_place, srf_update_llt_scratch,
    srf_update_pqr, srf_update_pqr_in_place, srf_update_pqr_scratch, touched_cols,
};

use crate::SqrtScalar;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::{Col, ColMut};

/// Errors of the filter kernels on numerically bad input (never a panic on data).
#[derive(Debug, Clone, PartialEq)]
pub enum FilterError {
    /// A factor or solution was NaN/inf (`what` names the stage).
    NotFinite { what: &'static str },
    /// A Cholesky pivot was not positive (`what` names the matrix).
    NotPositiveDefinite { what: &'static str },
    /// The feature Jacobian of a SLAM initialization is (numerically) singular.
    SingularFeatureJacobian { min_abs_diag: f64 },
}

impl std::fmt::Display for FilterError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FilterError::NotFinite { what } => write!(f, "non-finite values in {what}"),
            FilterError::NotPositiveDefinite { what } => {
                write!(f, "{what} is not positive definite")
            }
            FilterError::SingularFeatureJacobian { min_abs_diag } => write!(
                f,
                "feature Jacobian is singular (smallest |diag| of its triangular factor {min_abs_diag:e})"
            ),
        }
    }
}

impl std::error::Error for FilterError {}

// nalgebra and faer both define `sqrt`/`abs` on the scalar: the crate's helpers pick one.
pub(crate) use crate::util::{abs, one, sqrt, zero};

/// Runs an in-place update `f(δx, stack)` on a zeroed `δx` of `n` entries with a fresh workspace
/// of `req`: the body of every allocating wrapper (`srf_update_pqr`, `ekf_update_joseph`, …).
pub(crate) fn run_with_dx<S: SqrtScalar, R>(
    n: usize,
    req: StackReq,
    f: impl FnOnce(ColMut<'_, S>, &mut MemStack) -> R,
) -> (Col<S>, R) {
    let mut dx = Col::<S>::zeros(n);
    let mut buf = MemBuffer::new(req);
    let out = f(dx.as_mut(), MemStack::new(&mut buf));
    (dx, out)
}
