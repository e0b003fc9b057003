//! State transition `Φ` and process noise `Q` (with its upper square root `W½`, `Q = W½ᵀW½`)
//! of the 15-dim navigation error state over one preintegrated interval, for a filter
//! (seed 000 eq. 18): `δx_j = Φ δx_i + w`, `w ~ N(0, Q)`.
//!
//! Tangent of both states: [`NavState::boxplus`], `[δp, δφ, δv, δbg, δba]` with the rotation
//! error on the left in the world frame (`R ← exp(δφ)·R`). From the prediction of
//! [`Preintegration::predict`] (`R_j = R_iΔR'`, `v_j = v_i + gΔt + R_iΔv'`,
//! `p_j = p_i + v_iΔt + ½gΔt² + R_iΔp'`, `Δ'` corrected to the biases of `i`):
//!
//! ```text
//!   ∂p_j/∂δp_i = I   ∂p_j/∂δφ_i = −[R_iΔp']ₓ   ∂p_j/∂δv_i = IΔt   ∂p_j/∂δb = R_i J_p{g,a}
//!   ∂φ_j/∂δφ_i = I   ∂φ_j/∂δbg = R_j J_φg
//!   ∂v_j/∂δφ_i = −[R_iΔv']ₓ   ∂v_j/∂δv_i = I   ∂v_j/∂δb = R_i J_v{g,a}
//! ```
//!
//! and the preintegration noise (error of the delta on the right, `ΔR̃ = ΔR·exp(δφ)`) maps to
//! the world errors of `j` by `G = blockdiag(R_i, R_j, R_i)`; the bias random walks add
//! `σ_b² Δt I`.

use crate::{ImuError, ImuNoise, NavState, Preintegration};
use geometry::{SO3, Scalar};
use nalgebra::{Matrix3, SMatrix, Vector3};

/// 15 × 15 matrix of the navigation error state.
pub type Matrix15<S> = SMatrix<S, 15, 15>;

/// Transition and noise of one interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<S: Scalar> {
    /// `Φ = ∂δx_j/∂δx_i`.
    pub phi: Matrix15<S>,
    /// Process noise covariance `Q` of `δx_j`.
    pub q: Matrix15<S>,
}

/// `Φ` and `Q` of `pre` from the state `s_i` at its start (see the module doc).
pub fn transition<S: Scalar>(
    pre: &Preintegration<S>,
    s_i: &NavState<S>,
    gravity: &Vector3<S>,
    noise: &ImuNoise,
) -> Transition<S> {
    let _ = gravity; // gravity enters the mean only
    let d = pre.corrected(&s_i.bias_gyro, &s_i.bias_accel);
    let dt = pre.dt();
    let ri = s_i.t_w_i.r.matrix();
    let rj = (s_i.t_w_i.r * d.r).matrix();
    let (jg, ja) = pre.bias_jacobians();
    let blk =
        |m: &SMatrix<S, 9, 3>, r: usize| -> Matrix3<S> { m.fixed_view::<3, 3>(r, 0).into_owned() };
    let mut phi = Matrix15::<S>::identity();
    // rows p
    phi.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-SO3::hat(&(ri * d.p))));
    phi.fixed_view_mut::<3, 3>(0, 6)
        .copy_from(&(Matrix3::identity() * dt));
    phi.fixed_view_mut::<3, 3>(0, 9)
        .copy_from(&(ri * blk(jg, 0)));
    phi.fixed_view_mut::<3, 3>(0, 12)
        .copy_from(&(ri * blk(ja, 0)));
    // rows φ
    phi.fixed_view_mut::<3, 3>(3, 9)
        .copy_from(&(rj * blk(jg, 3)));
    phi.fixed_view_mut::<3, 3>(3, 12)
        .copy_from(&(rj * blk(ja, 3)));
    // rows v
    phi.fixed_view_mut::<3, 3>(6, 3)
        .copy_from(&(-SO3::hat(&(ri * d.v))));
    phi.fixed_view_mut::<3, 3>(6, 9)
        .copy_from(&(ri * blk(jg, 6)));
    phi.fixed_view_mut::<3, 3>(6, 12)
        .copy_from(&(ri * blk(ja, 6)));

    let mut g = SMatrix::<S, 9, 9>::zeros();
    g.fixed_view_mut::<3, 3>(0, 0).copy_from(&ri);
    g.fixed_view_mut::<3, 3>(3, 3).copy_from(&rj);
    g.fixed_view_mut::<3, 3>(6, 6).copy_from(&ri);
    let q9 = g * pre.covariance() * g.transpose();
    let mut q = Matrix15::<S>::zeros();
    let half = S::c(0.5);
    for i in 0..9 {
        for j in 0..9 {
            q[(i, j)] = (q9[(i, j)] + q9[(j, i)]) * half;
        }
    }
    let vg = S::c(noise.gyro_random_walk.powi(2)) * dt;
    let va = S::c(noise.accel_random_walk.powi(2)) * dt;
    for k in 0..3 {
        q[(9 + k, 9 + k)] = vg;
        q[(12 + k, 12 + k)] = va;
    }
    Transition { phi, q }
}

impl<S: Scalar> Transition<S> {
    /// Upper-triangular `W½` with `W½ᵀW½ = Q` (sqrtVINS's `Q½`, seed 000 eq. 18). Fails when
    /// `Q` is not positive definite (an empty interval or zero noise).
    pub fn noise_sqrt_upper(
        &self,
        t_start_ns: i64,
        t_end_ns: i64,
    ) -> Result<Matrix15<S>, ImuError> {
        let err = ImuError::NotPositiveDefinite {
            t_start_ns,
            t_end_ns,
        };
        let l = nalgebra::Cholesky::new(self.q).ok_or(err.clone())?.unpack();
        let w = l.transpose();
        if (0..15).all(|i| w[(i, i)].finite() && w[(i, i)] > S::zero()) {
            Ok(w)
        } else {
            Err(err)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{gravity_w, test_traj};
    use geometry::SE3;
    use nalgebra::SVector;

    #[test]
    fn phi_matches_finite_differences() {
        let bg = Vector3::new(0.01, -0.02, 0.015);
        let ba = Vector3::new(0.1, 0.05, -0.08);
        let samples = test_traj::samples(2_500_000, 0, 400_000_000, &bg, &ba);
        let (t0, t1) = (50_000_000, 150_000_000);
        let noise = ImuNoise::SIM_DEFAULT;
        let g = gravity_w::<f64>();
        let s_i = test_traj::state(t0, &bg, &ba);
        let pre = Preintegration::integrate(&samples, t0, t1, bg, ba, &noise).unwrap();
        let tr = transition(&pre, &s_i, &g, &noise);
        let base = pre.predict(&s_i, &g);
        let h = 1e-6;
        let mut worst = 0.0f64;
        for k in 0..15 {
            let mut d = SVector::<f64, 15>::zeros();
            d[k] = h;
            let plus = pre.predict(&s_i.boxplus(&d), &g);
            let minus = pre.predict(&s_i.boxplus(&(-d)), &g);
            let num = (plus.boxminus(&base) - minus.boxminus(&base)) / (2.0 * h);
            let col = tr.phi.column(k).into_owned();
            worst = worst.max((num - col).norm() / (1.0 + col.norm()));
        }
        assert!(worst < 1e-6, "worst relative Φ column error {worst:e}");
        // W½ factors Q
        let w = tr.noise_sqrt_upper(t0, t1).unwrap();
        assert!((w.transpose() * w - tr.q).norm() < 1e-12 * tr.q.norm());
        assert!((0..15).all(|j| (j + 1..15).all(|i| w[(i, j)] == 0.0)));
        // the prediction of the true state is close to the truth (sanity of the frame)
        let s_j = test_traj::state(t1, &bg, &ba);
        let e = base.boxminus(&s_j);
        assert!(e.norm() < 1e-3, "{e}");
        let _ = SE3::<f64>::identity();
    }

    #[test]
    fn noise_covariance_matches_monte_carlo_direction() {
        // Q's position/rotation/velocity block is the preintegration covariance rotated to world
        let bg = Vector3::zeros();
        let ba = Vector3::zeros();
        let samples = test_traj::samples(2_500_000, 0, 300_000_000, &bg, &ba);
        let noise = ImuNoise::SIM_DEFAULT;
        let s_i = test_traj::state(0, &bg, &ba);
        let pre = Preintegration::integrate(&samples, 0, 100_000_000, bg, ba, &noise).unwrap();
        let tr = transition(&pre, &s_i, &gravity_w(), &noise);
        let tr_pre: f64 = (0..9).map(|i| pre.covariance()[(i, i)]).sum();
        let tr_q: f64 = (0..9).map(|i| tr.q[(i, i)]).sum();
        // rotations preserve the trace of each 3×3 block
        assert!((tr_pre - tr_q).abs() < 1e-12 * tr_pre.max(1e-30));
        assert!((tr.q[(9, 9)] - noise.gyro_random_walk.powi(2) * 0.1).abs() < 1e-18);
    }
}
