//! Factors shared by the smoother and the filter.
//!
//! Pose perturbations follow [`imu::NavState::boxplus`]: `[δp, δφ]` with `p ← p + δp`,
//! `R ← exp(δφ)·R` (world frame, Basalt's convention), so a frame's 6 pose columns are the
//! first 6 columns of its 15-dim navigation state. Residuals are in distorted pixels,
//! `r = π(p_c) − z`, unweighted; the caller scales rows by `√w/σ`.

pub mod loss;
pub mod reproj;

pub use loss::Loss;
pub use reproj::{InvDistLandmark, ReprojInvDist, reproject_inv_dist};
