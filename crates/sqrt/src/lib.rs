//! Square-root linear algebra for both back ends, generic over f32/f64.
//!
//! Smoother side (seed 001): [`landmark`] blocks with in-place nullspace QR, the reduced camera
//! system [`rcs`] with LDLT, pivot-free flat-QR [`marg`]inalization, and the [`schur`] baselines.
//! Filter side (seed 000): [`filter`] — QR propagation with cloning, P-QR/SRF and LLT updates,
//! marginalization, SLAM initialization, Mahalanobis from U, and the EKF/Potter/Carlson/SRIF baselines.

pub mod filter;
pub mod gauge;
mod householder;
pub mod kernels;
pub mod landmark;
pub mod linearization;
pub mod marg;
pub mod rcs;
pub mod schur;
pub mod smoother_error;
#[cfg(test)]
mod smoother_testutil;
pub mod util;

/// Scalar bound of every kernel: rootvio's [`geometry::Scalar`] plus faer's real-field trait,
/// so that small blocks use nalgebra and large factorizations use faer on the same type.
pub trait SqrtScalar: geometry::Scalar + faer::traits::RealField {}
impl<T: geometry::Scalar + faer::traits::RealField> SqrtScalar for T {}
