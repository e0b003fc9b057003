//! Camera–IMU time offset `t_d` (`t_imu = t_cam + t_d`, ARCHITECTURE.md).
//!
//! An image stamped `t_cam` was taken when the IMU clock read `t_cam + t_d`, so a factor's IMU
//! pose is the pose at that IMU time. Shifting `t_d` by `dt` moves the pose along the motion:
//! `p ← p + v·dt`, `R ← R·exp(ω_i·dt) = exp(R·ω_i·dt)·R`, i.e. the pose tangent
//! `[δp, δφ] = [v, R·ω_i]·dt`. The chain rule through the factor's pose Jacobian gives
//! `∂r/∂t_d`.

use geometry::{SO3, Scalar};
use nalgebra::{SMatrix, SVector, Vector3};

/// `∂r/∂t_d` (per second) of a residual with pose Jacobian `d_pose` (∂r/∂[δp, δφ] of `T_w_i`),
/// given the IMU's orientation `r_w_i`, world velocity `vel_w` (m/s) and body angular rate
/// `omega_i` (rad/s, bias-corrected gyro) at the image's IMU time.
///
/// For a factor touching several poses (e.g. host and target of an inverse-distance
/// reprojection) that share one `t_d`, the caller sums the per-pose terms.
pub fn time_offset_jacobian<S: Scalar, const R: usize>(
    d_pose: &SMatrix<S, R, 6>,
    r_w_i: &SO3<S>,
    vel_w: &Vector3<S>,
    omega_i: &Vector3<S>,
) -> SVector<S, R> {
    d_pose.fixed_columns::<3>(0) * vel_w + d_pose.fixed_columns::<3>(3) * r_w_i.act(omega_i)
}
