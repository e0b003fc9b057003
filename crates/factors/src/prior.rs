//! Priors that fix the gauge (a pose for VO, position and yaw for VIO) or carry bias knowledge.
//!
//! Each prior returns its whitened residual `L·e` and Jacobian `L·∂e/∂δ` in the
//! [`imu::NavState::boxplus`] tangent: `[δp, δφ]` (`p ← p + δp`, `R ← exp(δφ)·R`) for poses,
//! `[δbg, δba]` (state columns 9..15) for biases. `L` is any square-root information
//! (`LᵀL = Σ⁻¹`); `from_sigmas` builds a diagonal one.

use geometry::{SE3, SO3, Scalar};
use imu::NavState;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// A whitened prior residual with `R` rows over `C` tangent columns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorResidual<S: Scalar, const R: usize, const C: usize> {
    /// `L·e`.
    pub r: SVector<S, R>,
    /// `L·∂e/∂δ`.
    pub d: SMatrix<S, R, C>,
}

fn diag<S: Scalar, const N: usize>(w: impl Fn(usize) -> f64) -> SMatrix<S, N, N> {
    SMatrix::from_fn(|i, j| if i == j { S::c(w(i)) } else { S::zero() })
}

/// `e = [p − p0, log(R·R0ᵀ)]` (world-frame rotation error) and its tangent Jacobian
/// `blockdiag(I, J_l⁻¹(e_φ))`.
fn pose_error<S: Scalar>(t_w_i: &SE3<S>, t0: &SE3<S>) -> (SVector<S, 6>, Matrix3<S>) {
    let e_phi = (t_w_i.r * t0.r.inverse()).log();
    let mut e = SVector::<S, 6>::zeros();
    e.fixed_rows_mut::<3>(0).copy_from(&(t_w_i.t - t0.t));
    e.fixed_rows_mut::<3>(3).copy_from(&e_phi);
    (e, SO3::left_jacobian_inv(&e_phi))
}

/// 6-DoF prior on one IMU pose `T_w_i` (the VO gauge, or a marginalization-free anchor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosePrior<S: Scalar> {
    /// The prior mean `T_w_i0`.
    pub t_w_i: SE3<S>,
    /// Square-root information over `[p, φ]`.
    pub sqrt_info: SMatrix<S, 6, 6>,
}

impl<S: Scalar> PosePrior<S> {
    /// Diagonal weight from standard deviations (m, rad), which must be positive.
    pub fn from_sigmas(t_w_i: SE3<S>, sigma_p: f64, sigma_rot: f64) -> Self {
        Self {
            t_w_i,
            sqrt_info: diag(|i| 1.0 / if i < 3 { sigma_p } else { sigma_rot }),
        }
    }

    /// Whitened residual `L·[p − p0, log(R·R0ᵀ)]` and its Jacobian w.r.t. `[δp, δφ]`.
    pub fn linearize(&self, t_w_i: &SE3<S>) -> PriorResidual<S, 6, 6> {
        let (e, jl_inv) = pose_error(t_w_i, &self.t_w_i);
        let mut d = SMatrix::<S, 6, 6>::identity();
        d.fixed_view_mut::<3, 3>(3, 3).copy_from(&jl_inv);
        PriorResidual {
            r: self.sqrt_info * e,
            d: self.sqrt_info * d,
        }
    }
}

/// Position + yaw prior (4 rows) on one IMU pose: the 4-DoF gauge of visual-inertial
/// odometry (gravity makes roll and pitch observable, global position and yaw are not).
///
/// Yaw is the world-z component of the world-frame rotation error, `e_zᵀ·log(R·R0ᵀ)`, so a
/// rotation about world z by θ (the unobservable direction) gives exactly θ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosYawPrior<S: Scalar> {
    /// The prior mean `T_w_i0` (its roll and pitch are not constrained).
    pub t_w_i: SE3<S>,
    /// Square-root information over `[p, yaw]`.
    pub sqrt_info: SMatrix<S, 4, 4>,
}

impl<S: Scalar> PosYawPrior<S> {
    /// Diagonal weight from standard deviations (m, rad), which must be positive.
    pub fn from_sigmas(t_w_i: SE3<S>, sigma_p: f64, sigma_yaw: f64) -> Self {
        Self {
            t_w_i,
            sqrt_info: diag(|i| 1.0 / if i < 3 { sigma_p } else { sigma_yaw }),
        }
    }

    /// Whitened residual `L·[p − p0, e_zᵀ log(R·R0ᵀ)]` and its Jacobian w.r.t. `[δp, δφ]`.
    pub fn linearize(&self, t_w_i: &SE3<S>) -> PriorResidual<S, 4, 6> {
        let (e6, jl_inv) = pose_error(t_w_i, &self.t_w_i);
        let e = SVector::<S, 4>::new(e6[0], e6[1], e6[2], e6[5]);
        let mut d = SMatrix::<S, 4, 6>::zeros();
        d.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        d.fixed_view_mut::<1, 3>(3, 3).copy_from(&jl_inv.row(2));
        PriorResidual {
            r: self.sqrt_info * e,
            d: self.sqrt_info * d,
        }
    }
}

/// Prior on the IMU biases `[bg, ba]` (e.g. from a static initialization).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BiasPrior<S: Scalar> {
    /// Prior gyroscope bias, rad/s.
    pub bias_gyro: Vector3<S>,
    /// Prior accelerometer bias, m/s².
    pub bias_accel: Vector3<S>,
    /// Square-root information over `[bg, ba]`.
    pub sqrt_info: SMatrix<S, 6, 6>,
}

impl<S: Scalar> BiasPrior<S> {
    /// Diagonal weight from standard deviations (rad/s, m/s²), which must be positive.
    pub fn from_sigmas(
        bias_gyro: Vector3<S>,
        bias_accel: Vector3<S>,
        sigma_gyro: f64,
        sigma_accel: f64,
    ) -> Self {
        Self {
            bias_gyro,
            bias_accel,
            sqrt_info: diag(|i| 1.0 / if i < 3 { sigma_gyro } else { sigma_accel }),
        }
    }

    /// Whitened residual `L·[bg − bg0, ba − ba0]` and its Jacobian `L` w.r.t. `[δbg, δba]`
    /// (columns 9..15 of the state tangent).
    pub fn linearize(&self, s: &NavState<S>) -> PriorResidual<S, 6, 6> {
        let mut e = SVector::<S, 6>::zeros();
        e.fixed_rows_mut::<3>(0)
            .copy_from(&(s.bias_gyro - self.bias_gyro));
        e.fixed_rows_mut::<3>(3)
            .copy_from(&(s.bias_accel - self.bias_accel));
        PriorResidual {
            r: self.sqrt_info * e,
            d: self.sqrt_info,
        }
    }
}
