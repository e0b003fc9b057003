//! Factors shared by the smoother and the filter.
//!
//! Pose perturbations follow [`imu::NavState::boxplus`]: `[δp, δφ]` with `p ← p + δp`,
//! `R ← exp(δφ)·R` (world frame, Basalt's convention), so a frame's 6 pose columns are the
//! first 6 columns of its 15-dim navigation state. Extrinsics `T_i_c` are perturbed the same
//! way. Reprojection residuals are in distorted pixels, `r = π(p_c) − z`, unweighted; the
//! caller scales rows by `√w/σ`. IMU factors and priors return whitened residuals.

pub mod imu_factor;
pub mod loss;
pub mod prior;
pub mod reproj;
pub mod time_offset;

#[cfg(test)]
mod test_util;
#[cfg(test)]
mod tests;

pub use imu_factor::{ImuFactor, imu_factor, imu_factor_with_sqrt_info};
pub use loss::Loss;
pub use prior::{BiasPrior, PosYawPrior, PosePrior, PriorResidual};
pub use reproj::{
    InvDistLandmark, InvDistPair, ReprojGlobal, ReprojInvDist, ReprojInvDistCalib,
    reproject_global, reproject_inv_dist, reproject_inv_dist_calib, reproject_inv_dist_pair,
    reproject_inv_dist_pair_fej, reproject_inv_dist_pair_residual, reproject_inv_dist_residual,
};
pub use time_offset::time_offset_jacobian;
