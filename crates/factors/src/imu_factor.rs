//! The IMU factor between two navigation states: the whitened preintegration residual (9 rows)
//! and the bias random walk (6 rows), with first-estimate Jacobians.

use geometry::Scalar;
use imu::{BiasResidual, ImuError, ImuNoise, NavState, Preintegration};
use nalgebra::{SMatrix, SVector, Vector3};

/// A linearized, whitened IMU factor.
///
/// Rows: `[L·[r_p, r_φ, r_v], w ⊙ [bg_j − bg_i, ba_j − ba_i]]` with `L` the preintegration's
/// square-root information ([`Preintegration::sqrt_info`]) and `w = 1/(σ_b·√Δt)`
/// ([`BiasResidual`]). Columns: the [`NavState::boxplus`] tangent `[δp, δφ, δv, δbg, δba]` of
/// state `i` (`d_i`) and `j` (`d_j`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuFactor<S: Scalar> {
    /// Whitened residual at the current states.
    pub r: SVector<S, 15>,
    /// ∂r/∂δx_i at the linearization states.
    pub d_i: SMatrix<S, 15, 15>,
    /// ∂r/∂δx_j at the linearization states.
    pub d_j: SMatrix<S, 15, 15>,
}

/// The IMU factor over `pre` between states `i` and `j`: residual at `cur_i`, `cur_j`,
/// Jacobians at `lin_i`, `lin_j` (first-estimate Jacobians: pass the states at which the
/// factor was first linearized, e.g. before marginalization, to keep the unobservable
/// directions consistent; pass `cur` twice for plain Gauss–Newton).
///
/// The bias rows use Δt of `pre` (not the states' time stamps). Errors: the covariance of
/// `pre` is not positive definite, or Δt / the random-walk densities are not positive.
pub fn imu_factor<S: Scalar>(
    pre: &Preintegration<S>,
    noise: &ImuNoise,
    gravity: &Vector3<S>,
    cur_i: &NavState<S>,
    cur_j: &NavState<S>,
    lin_i: &NavState<S>,
    lin_j: &NavState<S>,
) -> Result<ImuFactor<S>, ImuError> {
    let l = pre.sqrt_info()?;
    imu_factor_with_sqrt_info(pre, &l, noise, gravity, cur_i, cur_j, lin_i, lin_j)
}

/// [`imu_factor`] with a precomputed `L = pre.sqrt_info()` (a relinearization in the same
/// window need not refactor the 9×9 covariance).
#[allow(clippy::too_many_arguments)]
pub fn imu_factor_with_sqrt_info<S: Scalar>(
    pre: &Preintegration<S>,
    sqrt_info: &SMatrix<S, 9, 9>,
    noise: &ImuNoise,
    gravity: &Vector3<S>,
    cur_i: &NavState<S>,
    cur_j: &NavState<S>,
    lin_i: &NavState<S>,
    lin_j: &NavState<S>,
) -> Result<ImuFactor<S>, ImuError> {
    // the bias walk spans the preintegration interval
    let bias = BiasResidual::new(
        &NavState {
            t_ns: pre.t_start_ns(),
            ..*cur_i
        },
        &NavState {
            t_ns: pre.t_end_ns(),
            ..*cur_j
        },
        noise,
    )?;
    let r9 = pre.residual(cur_i, cur_j, gravity);
    let lin = pre.linearize(lin_i, lin_j, gravity);
    let mut r = SVector::<S, 15>::zeros();
    r.fixed_rows_mut::<9>(0).copy_from(&(sqrt_info * r9));
    r.fixed_rows_mut::<6>(9).copy_from(&bias.weighted());
    let mut d_i = SMatrix::<S, 15, 15>::zeros();
    let mut d_j = SMatrix::<S, 15, 15>::zeros();
    d_i.fixed_rows_mut::<9>(0).copy_from(&(sqrt_info * lin.d_i));
    d_j.fixed_view_mut::<9, 9>(0, 0)
        .copy_from(&(sqrt_info * lin.d_j));
    for k in 0..6 {
        let w = bias.sqrt_info_diag[k];
        d_i[(9 + k, 9 + k)] = -w;
        d_j[(9 + k, 9 + k)] = w;
    }
    Ok(ImuFactor { r, d_i, d_j })
}
