//! IMU preintegration between two frame times, its residual, Jacobians and weight.
//!
//! Integration scheme (per step between consecutive knots k, k+1 of the piecewise-linear IMU
//! signal, h = t_{k+1} − t_k, inputs averaged over the two knots and corrected by the
//! linearization biases): `ΔR ← ΔR·exp(ω̄h)`, `a_w = ΔR·exp(½ω̄h)·ā`, `Δp ← Δp + Δv h + ½a_w h²`,
//! `Δv ← Δv + a_w h`. Basalt holds one sample over each step (first order); averaging the two
//! knots makes the same structure second order. The interval ends are knots linearly
//! interpolated between the bracketing samples.

use crate::{ImuError, ImuNoise, NavState};
use geometry::{SE3, SO3, Scalar};
use measurement::ImuSample;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

type Matrix9<S> = SMatrix<S, 9, 9>;
type Matrix9x3<S> = SMatrix<S, 9, 3>;

/// Block offsets of the `[p, φ, v]` layout.
const P: usize = 0;
const PHI: usize = 3;
const V: usize = 6;

/// A preintegrated delta in the frame of the start IMU pose `i` (gravity removed):
/// `ΔR = R_iᵀR_j`, `Δv = R_iᵀ(v_j − v_i − gΔt)`, `Δp = R_iᵀ(p_j − p_i − v_iΔt − ½gΔt²)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Delta<S: Scalar> {
    /// Delta rotation ΔR.
    pub r: SO3<S>,
    /// Delta velocity Δv, m/s.
    pub v: Vector3<S>,
    /// Delta position Δp, m.
    pub p: Vector3<S>,
}

/// Residual of one preintegration factor and its Jacobians.
///
/// `r = [r_p, r_φ, r_v]` (Forster et al. TRO 2017 eq. 45, Basalt's order):
/// `r_p = R_iᵀ(p_j − p_i − v_iΔt − ½gΔt²) − Δp'`, `r_φ = log(ΔR'ᵀ R_iᵀ R_j)`,
/// `r_v = R_iᵀ(v_j − v_i − gΔt) − Δv'`, with `Δ'` the delta corrected to the biases of `i`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuResidual<S: Scalar> {
    /// Unweighted residual `[r_p, r_φ, r_v]`.
    pub r: SVector<S, 9>,
    /// ∂r/∂δx_i, columns `[δp, δφ, δv, δbg, δba]` of [`NavState::boxplus`].
    pub d_i: SMatrix<S, 9, 15>,
    /// ∂r/∂δx_j, columns `[δp, δφ, δv]` (the biases of `j` do not enter).
    pub d_j: SMatrix<S, 9, 9>,
}

/// Preintegrated IMU measurements over `[t_start_ns, t_end_ns]`, linearized at fixed biases.
///
/// Holds the delta, its 9×9 covariance over the error `[δp, δφ, δv]` (true ⊕ error = measured,
/// rotation error on the right: `ΔR̃ = ΔR·exp(δφ)`), and the first-order bias Jacobians
/// `∂[Δp, ΔR, Δv]/∂(bg, ba)` in the same error representation (Forster et al. eq. 44).
#[derive(Clone, Debug, PartialEq)]
pub struct Preintegration<S: Scalar> {
    t_start_ns: i64,
    t_end_ns: i64,
    bias_gyro_lin: Vector3<S>,
    bias_accel_lin: Vector3<S>,
    delta: Delta<S>,
    cov: Matrix9<S>,
    d_bg: Matrix9x3<S>,
    d_ba: Matrix9x3<S>,
    gyro_var: S,
    accel_var: S,
}

fn sample_s<S: Scalar>(g: &Vector3<f64>, a: &Vector3<f64>) -> (Vector3<S>, Vector3<S>) {
    (g.map(S::c), a.map(S::c))
}

/// Linear interpolation of two samples at `t_ns` (in f64; `a.t_ns < b.t_ns`).
fn lerp(a: &ImuSample, b: &ImuSample, t_ns: i64) -> (Vector3<f64>, Vector3<f64>) {
    let u = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
    (
        a.gyro + (b.gyro - a.gyro) * u,
        a.accel + (b.accel - a.accel) * u,
    )
}

/// An interval between two IMU samples longer than this is a gap (samples lost) whose
/// interpolated measurement cannot be trusted as a measurement, ns: 250 ms. Shorter holes are
/// bridged by the interpolation alone (weakening the factor there made the smoother drift when
/// the frames of the hole were lost too).
pub const GAP_NS: i64 = 250_000_000;
/// Standard deviation of the accelerometer's deviation from the interpolated one inside a gap,
/// per second of gap, m/s² / s.
pub const GAP_ACCEL_PER_S: f64 = 2.0;
/// Standard deviation of the gyroscope's deviation inside a gap, per second of gap, rad/s / s.
pub const GAP_GYRO_PER_S: f64 = 0.5;

fn ns_to_s<S: Scalar>(dt_ns: i64) -> S {
    S::c(dt_ns as f64 * 1e-9)
}

impl<S: Scalar> Preintegration<S> {
    /// An empty preintegration starting at `t_start_ns`, linearized at the given biases.
    pub fn new(
        t_start_ns: i64,
        bias_gyro_lin: Vector3<S>,
        bias_accel_lin: Vector3<S>,
        noise: &ImuNoise,
    ) -> Self {
        Self {
            t_start_ns,
            t_end_ns: t_start_ns,
            bias_gyro_lin,
            bias_accel_lin,
            delta: Delta {
                r: SO3::identity(),
                v: Vector3::zeros(),
                p: Vector3::zeros(),
            },
            cov: Matrix9::zeros(),
            d_bg: Matrix9x3::zeros(),
            d_ba: Matrix9x3::zeros(),
            gyro_var: S::c(noise.gyro_noise_density.powi(2)),
            accel_var: S::c(noise.accel_noise_density.powi(2)),
        }
    }

    /// Preintegrates `samples` over `[t_start_ns, t_end_ns]` (see [`Preintegration::extend`]).
    pub fn integrate(
        samples: &[ImuSample],
        t_start_ns: i64,
        t_end_ns: i64,
        bias_gyro_lin: Vector3<S>,
        bias_accel_lin: Vector3<S>,
        noise: &ImuNoise,
    ) -> Result<Self, ImuError> {
        let mut p = Self::new(t_start_ns, bias_gyro_lin, bias_accel_lin, noise);
        p.extend(samples, t_end_ns)?;
        Ok(p)
    }

    /// Extends the interval from its current end to `t_end_ns`.
    ///
    /// `samples` must contain one sample at or before the current end and one at or after
    /// `t_end_ns`, strictly increasing and finite in between; samples outside are ignored. On
    /// error `self` is unchanged.
    pub fn extend(&mut self, samples: &[ImuSample], t_end_ns: i64) -> Result<(), ImuError> {
        let t0 = self.t_end_ns;
        if t_end_ns < t0 {
            return Err(ImuError::BackwardInterval {
                t_start_ns: t0,
                t_end_ns,
            });
        }
        if t_end_ns == t0 {
            return Ok(());
        }
        let (lo, hi) = Self::window(samples, t0, t_end_ns)?;
        // knots: t0 (interpolated), samples strictly inside, t_end (interpolated)
        let (g0, a0) = lerp(&samples[lo], &samples[lo + 1], t0);
        let mut prev = (t0, g0, a0);
        for (i, s) in samples.iter().enumerate().take(hi).skip(lo + 1) {
            self.step(&prev, &(s.t_ns, s.gyro, s.accel));
            self.gap_noise(s.t_ns - prev.0, s.t_ns - samples[i - 1].t_ns);
            prev = (s.t_ns, s.gyro, s.accel);
        }
        let (g1, a1) = lerp(&samples[hi - 1], &samples[hi], t_end_ns);
        self.step(&prev, &(t_end_ns, g1, a1));
        self.gap_noise(t_end_ns - prev.0, samples[hi].t_ns - samples[hi - 1].t_ns);
        self.t_end_ns = t_end_ns;
        Ok(())
    }

    /// Indices `(lo, hi)`: last sample ≤ t0 and first sample ≥ t1 (t0 < t1), validated.
    fn window(samples: &[ImuSample], t0: i64, t1: i64) -> Result<(usize, usize), ImuError> {
        let not_covered = || ImuError::NotCovered {
            t_start_ns: t0,
            t_end_ns: t1,
            first_ns: samples.first().map(|s| s.t_ns),
            last_ns: samples.last().map(|s| s.t_ns),
        };
        let k = samples.partition_point(|s| s.t_ns <= t0);
        let hi = samples.partition_point(|s| s.t_ns < t1);
        if k == 0 || hi >= samples.len() {
            return Err(not_covered());
        }
        let lo = k - 1;
        if hi <= lo {
            // only possible for unsorted input: report the first inversion
            let i = (1..samples.len())
                .find(|&i| samples[i].t_ns <= samples[i - 1].t_ns)
                .unwrap_or(1);
            return Err(ImuError::Unsorted {
                index: i,
                t_ns: samples[i].t_ns,
                prev_ns: samples[i - 1].t_ns,
            });
        }
        for (i, s) in samples.iter().enumerate().take(hi + 1).skip(lo) {
            if !(s.gyro.iter().chain(s.accel.iter()).all(|x| x.is_finite())) {
                return Err(ImuError::NonFinite {
                    index: i,
                    t_ns: s.t_ns,
                });
            }
            if i > lo && s.t_ns <= samples[i - 1].t_ns {
                return Err(ImuError::Unsorted {
                    index: i,
                    t_ns: s.t_ns,
                    prev_ns: samples[i - 1].t_ns,
                });
            }
        }
        Ok((lo, hi))
    }

    /// A step of `h_ns` inside an interval of `span_ns` between two samples: over
    /// [`GAP_NS`] the interval is an IMU gap (samples lost), and the interpolated measurement
    /// can be far from the motion; the unknown deviation (accelerometer [`GAP_ACCEL_PER_S`]
    /// and gyroscope [`GAP_GYRO_PER_S`] per second of gap, held over the step) is added to
    /// the covariance, so that the factor across the gap weighs what it knows.
    fn gap_noise(&mut self, h_ns: i64, span_ns: i64) {
        if span_ns <= GAP_NS || h_ns <= 0 {
            return;
        }
        let span = span_ns as f64 * 1e-9;
        let h = h_ns as f64 * 1e-9;
        let (sa, sg) = (GAP_ACCEL_PER_S * span, GAP_GYRO_PER_S * span);
        // a constant deviation u over h moves δφ by h u_g, δv by h u_a and δp by ½ h² u_a;
        // each added on its own (no correlation: a well-conditioned covariance in f32 too)
        let var = [0.5 * h * h * sa, h * sg, h * sa].map(|x| S::c(x * x));
        for (k, v) in var.iter().enumerate() {
            for i in 0..3 {
                self.cov[(3 * k + i, 3 * k + i)] += *v;
            }
        }
    }

    /// One mid-point step between knots `a` and `b` (time ns, gyro, accel), propagating the
    /// delta, the covariance `Σ ← FΣFᵀ + h(σ_g² ĜgĜgᵀ + σ_a² ĜaĜaᵀ)` and the bias Jacobians
    /// `J ← FJ − hĜ` (Forster et al. TRO 2017 App. A–B, adapted to the mid-rotation scheme).
    fn step(
        &mut self,
        a: &(i64, Vector3<f64>, Vector3<f64>),
        b: &(i64, Vector3<f64>, Vector3<f64>),
    ) {
        let h: S = ns_to_s(b.0 - a.0);
        let half = S::c(0.5);
        let (ga, aa) = sample_s::<S>(&a.1, &a.2);
        let (gb, ab) = sample_s::<S>(&b.1, &b.2);
        let w = (ga + gb) * half - self.bias_gyro_lin;
        let acc = (aa + ab) * half - self.bias_accel_lin;
        let wh = w * h;
        let wh_half = wh * half;
        let e_full = SO3::exp(&wh);
        let e_half = SO3::exp(&wh_half);
        let r = self.delta.r;
        let r_mid = r * e_half;
        let rm = r_mid.matrix();
        let a_w = rm * acc;

        // ∂a_w/∂δφ = −R [exp(½ω̄h) ā]ₓ
        let psi: Matrix3<S> = -(r.matrix() * SO3::hat(&e_half.act(&acc)));
        let mut f = Matrix9::<S>::identity();
        f.fixed_view_mut::<3, 3>(P, PHI)
            .copy_from(&(psi * (half * h * h)));
        f.fixed_view_mut::<3, 3>(P, V)
            .copy_from(&(Matrix3::identity() * h));
        f.fixed_view_mut::<3, 3>(PHI, PHI)
            .copy_from(&e_full.inverse().matrix());
        f.fixed_view_mut::<3, 3>(V, PHI).copy_from(&(psi * h));

        // Ĝ = G/h for gyro and accel noise (and minus the bias Jacobian increments)
        let m: Matrix3<S> = rm * SO3::hat(&acc) * SO3::right_jacobian(&wh_half);
        let mut gg = Matrix9x3::<S>::zeros();
        gg.fixed_view_mut::<3, 3>(P, 0)
            .copy_from(&(m * (S::c(-0.25) * h * h)));
        gg.fixed_view_mut::<3, 3>(PHI, 0)
            .copy_from(&SO3::right_jacobian(&wh));
        gg.fixed_view_mut::<3, 3>(V, 0)
            .copy_from(&(m * (-half * h)));
        let mut gacc = Matrix9x3::<S>::zeros();
        gacc.fixed_view_mut::<3, 3>(P, 0)
            .copy_from(&(rm * (half * h)));
        gacc.fixed_view_mut::<3, 3>(V, 0).copy_from(&rm);

        self.cov = f * self.cov * f.transpose()
            + (gg * gg.transpose() * self.gyro_var + gacc * gacc.transpose() * self.accel_var) * h;
        self.d_bg = f * self.d_bg - gg * h;
        self.d_ba = f * self.d_ba - gacc * h;

        self.delta.p += self.delta.v * h + a_w * (half * h * h);
        self.delta.v += a_w * h;
        self.delta.r = r * e_full;
    }

    /// Start time, ns.
    pub fn t_start_ns(&self) -> i64 {
        self.t_start_ns
    }

    /// End time, ns.
    pub fn t_end_ns(&self) -> i64 {
        self.t_end_ns
    }

    /// Interval length Δt, s.
    pub fn dt(&self) -> S {
        ns_to_s(self.t_end_ns - self.t_start_ns)
    }

    /// Linearization biases (gyro, accel).
    pub fn bias_lin(&self) -> (Vector3<S>, Vector3<S>) {
        (self.bias_gyro_lin, self.bias_accel_lin)
    }

    /// The delta at the linearization biases.
    pub fn delta(&self) -> &Delta<S> {
        &self.delta
    }

    /// Covariance of `[δp, δφ, δv]`.
    pub fn covariance(&self) -> &SMatrix<S, 9, 9> {
        &self.cov
    }

    /// Bias Jacobians `(∂[Δp, ΔR, Δv]/∂bg, ∂[Δp, ΔR, Δv]/∂ba)`, rows `[p, φ, v]`.
    pub fn bias_jacobians(&self) -> (&SMatrix<S, 9, 3>, &SMatrix<S, 9, 3>) {
        (&self.d_bg, &self.d_ba)
    }

    /// The delta corrected to first order for biases `(bg, ba)` (Forster et al. eq. 44):
    /// `ΔR' = ΔR·exp(J_φg δbg)`, `Δv' = Δv + J_vg δbg + J_va δba`, `Δp'` likewise.
    pub fn corrected(&self, bg: &Vector3<S>, ba: &Vector3<S>) -> Delta<S> {
        let d = self.d_bg * (bg - self.bias_gyro_lin) + self.d_ba * (ba - self.bias_accel_lin);
        Delta {
            r: self.delta.r * SO3::exp(&d.fixed_rows::<3>(PHI).into_owned()),
            v: self.delta.v + d.fixed_rows::<3>(V),
            p: self.delta.p + d.fixed_rows::<3>(P),
        }
    }

    /// Predicts the state at `t_end_ns` from `s_i` (biases carried over):
    /// `R_j = R_iΔR'`, `v_j = v_i + gΔt + R_iΔv'`, `p_j = p_i + v_iΔt + ½gΔt² + R_iΔp'`.
    pub fn predict(&self, s_i: &NavState<S>, gravity: &Vector3<S>) -> NavState<S> {
        let d = self.corrected(&s_i.bias_gyro, &s_i.bias_accel);
        let dt = self.dt();
        let r_i = s_i.t_w_i.r;
        NavState {
            t_ns: self.t_end_ns,
            t_w_i: SE3::new(
                r_i * d.r,
                s_i.t_w_i.t + s_i.vel_w * dt + gravity * (S::c(0.5) * dt * dt) + r_i.act(&d.p),
            ),
            vel_w: s_i.vel_w + gravity * dt + r_i.act(&d.v),
            bias_gyro: s_i.bias_gyro,
            bias_accel: s_i.bias_accel,
        }
    }

    /// Residual parts shared by [`Self::residual`] and [`Self::linearize`].
    fn residual_parts(
        &self,
        s_i: &NavState<S>,
        s_j: &NavState<S>,
        gravity: &Vector3<S>,
    ) -> (SVector<S, 9>, Delta<S>, Vector3<S>, Vector3<S>) {
        let d = self.corrected(&s_i.bias_gyro, &s_i.bias_accel);
        let dt = self.dt();
        let ri_inv = s_i.t_w_i.r.inverse();
        let x_p = s_j.t_w_i.t - s_i.t_w_i.t - s_i.vel_w * dt - gravity * (S::c(0.5) * dt * dt);
        let x_v = s_j.vel_w - s_i.vel_w - gravity * dt;
        let r_phi = (d.r.inverse() * ri_inv * s_j.t_w_i.r).log();
        let mut r = SVector::<S, 9>::zeros();
        r.fixed_rows_mut::<3>(P)
            .copy_from(&(ri_inv.act(&x_p) - d.p));
        r.fixed_rows_mut::<3>(PHI).copy_from(&r_phi);
        r.fixed_rows_mut::<3>(V)
            .copy_from(&(ri_inv.act(&x_v) - d.v));
        (r, d, x_p, x_v)
    }

    /// Unweighted residual `[r_p, r_φ, r_v]` (see [`ImuResidual`]). The states' time stamps are
    /// not checked; the preintegration's own Δt is used.
    pub fn residual(
        &self,
        s_i: &NavState<S>,
        s_j: &NavState<S>,
        gravity: &Vector3<S>,
    ) -> SVector<S, 9> {
        self.residual_parts(s_i, s_j, gravity).0
    }

    /// Residual and its analytic Jacobians in the [`NavState::boxplus`] tangent.
    pub fn linearize(
        &self,
        s_i: &NavState<S>,
        s_j: &NavState<S>,
        gravity: &Vector3<S>,
    ) -> ImuResidual<S> {
        let (r, _, x_p, x_v) = self.residual_parts(s_i, s_j, gravity);
        let dt = self.dt();
        let ri_t = s_i.t_w_i.r.matrix().transpose();
        let rj_t = s_j.t_w_i.r.matrix().transpose();
        let r_phi = r.fixed_rows::<3>(PHI).into_owned();
        let jr_inv = SO3::right_jacobian_inv(&r_phi);
        let psi = self.d_bg.fixed_rows::<3>(PHI) * (s_i.bias_gyro - self.bias_gyro_lin);
        let j_phi_bg: Matrix3<S> = -(SO3::left_jacobian_inv(&r_phi)
            * SO3::right_jacobian(&psi)
            * self.d_bg.fixed_rows::<3>(PHI));
        let jrr: Matrix3<S> = jr_inv * rj_t;

        let mut d_i = SMatrix::<S, 9, 15>::zeros();
        d_i.fixed_view_mut::<3, 3>(P, 0).copy_from(&(-ri_t));
        d_i.fixed_view_mut::<3, 3>(P, 3)
            .copy_from(&(ri_t * SO3::hat(&x_p)));
        d_i.fixed_view_mut::<3, 3>(P, 6).copy_from(&(-ri_t * dt));
        d_i.fixed_view_mut::<3, 3>(P, 9)
            .copy_from(&(-self.d_bg.fixed_rows::<3>(P)));
        d_i.fixed_view_mut::<3, 3>(P, 12)
            .copy_from(&(-self.d_ba.fixed_rows::<3>(P)));
        d_i.fixed_view_mut::<3, 3>(PHI, 3).copy_from(&(-jrr));
        d_i.fixed_view_mut::<3, 3>(PHI, 9).copy_from(&j_phi_bg);
        d_i.fixed_view_mut::<3, 3>(V, 3)
            .copy_from(&(ri_t * SO3::hat(&x_v)));
        d_i.fixed_view_mut::<3, 3>(V, 6).copy_from(&(-ri_t));
        d_i.fixed_view_mut::<3, 3>(V, 9)
            .copy_from(&(-self.d_bg.fixed_rows::<3>(V)));
        d_i.fixed_view_mut::<3, 3>(V, 12)
            .copy_from(&(-self.d_ba.fixed_rows::<3>(V)));

        let mut d_j = SMatrix::<S, 9, 9>::zeros();
        d_j.fixed_view_mut::<3, 3>(P, 0).copy_from(&ri_t);
        d_j.fixed_view_mut::<3, 3>(PHI, 3).copy_from(&jrr);
        d_j.fixed_view_mut::<3, 3>(V, 6).copy_from(&ri_t);
        ImuResidual { r, d_i, d_j }
    }

    /// Square-root information weight: upper-triangular `L` with `LᵀL = Σ⁻¹`, so that
    /// `‖L r‖²` is the Mahalanobis cost (seed 001 eq. 1 absorbs `W^{1/2}` into the residual).
    ///
    /// Computed without forming Σ⁻¹: with the reversal permutation P, `PΣP = CCᵀ` (Cholesky),
    /// so `Σ = UUᵀ` with `U = PCP` upper, and `L = U⁻¹ = P C⁻¹ P` by a triangular solve.
    pub fn sqrt_info(&self) -> Result<SMatrix<S, 9, 9>, ImuError> {
        let err = || ImuError::NotPositiveDefinite {
            t_start_ns: self.t_start_ns,
            t_end_ns: self.t_end_ns,
        };
        let half = S::c(0.5);
        let rev = Matrix9::<S>::from_fn(|i, j| {
            (self.cov[(8 - i, 8 - j)] + self.cov[(8 - j, 8 - i)]) * half
        });
        let c = nalgebra::Cholesky::new(rev).ok_or_else(err)?.unpack();
        if !(0..9).all(|i| c[(i, i)].finite() && c[(i, i)] > S::zero()) {
            return Err(err());
        }
        let c_inv = c
            .solve_lower_triangular(&Matrix9::identity())
            .ok_or_else(err)?;
        let l = Matrix9::<S>::from_fn(|i, j| c_inv[(8 - i, 8 - j)]);
        if l.iter().all(|x| x.finite()) {
            Ok(l)
        } else {
            Err(err())
        }
    }
}

#[cfg(test)]
mod tests;
