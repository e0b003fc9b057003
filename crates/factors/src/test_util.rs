//! Shared test fixtures: one real calibration per camera model, poses, the `[δp, δφ]`
//! retraction, and a central-difference Jacobian checker.

use camera::{Camera, CameraModelKind};
use geometry::{SE3, SO3, Scalar};
use nalgebra::{SMatrix, SVector, Vector3};

/// One real calibration per model (values from /work/shared/data/calib, as in the camera
/// crate's tests): label, camera, image width, height.
pub fn cameras<S: Scalar>() -> Vec<(&'static str, Camera<S>, f64, f64)> {
    use CameraModelKind::*;
    let mk = |k, p: &[f64]| Camera::<f64>::from_params(k, p).unwrap().cast();
    vec![
        (
            "euroc-cam0-radtan",
            mk(
                PinholeRadtan,
                &[
                    458.654,
                    457.296,
                    367.215,
                    248.375,
                    -0.28340811,
                    0.07395907,
                    0.00019359,
                    1.76187114e-05,
                ],
            ),
            752.0,
            480.0,
        ),
        (
            "tumvi-cam0-kb4",
            mk(
                KannalaBrandt4,
                &[
                    190.97847715128717,
                    190.9733070521226,
                    254.93170605935475,
                    256.8974428996504,
                    0.0034823894022493434,
                    0.0007150348452162257,
                    -0.0020532361418706202,
                    0.00020293673591811182,
                ],
            ),
            512.0,
            512.0,
        ),
        (
            "euroc-cam0-ds",
            mk(
                DoubleSphere,
                &[
                    349.7560023050409,
                    348.72454229977037,
                    365.89440762590149,
                    249.32995565708704,
                    -0.2409573942178872,
                    0.566996899163044,
                ],
            ),
            752.0,
            480.0,
        ),
        (
            "euroc-cam0-eucm",
            mk(
                Eucm,
                &[
                    460.76484651566466,
                    459.4051018049483,
                    365.8937161309615,
                    249.33499869752444,
                    0.5903365915227143,
                    1.127468196965374,
                ],
            ),
            752.0,
            480.0,
        ),
    ]
}

/// A pose from a translation and a rotation vector.
pub fn pose<S: Scalar>(t: [f64; 3], w: [f64; 3]) -> SE3<S> {
    SE3::new(
        SO3::exp(&Vector3::new(w[0], w[1], w[2])),
        Vector3::new(t[0], t[1], t[2]),
    )
    .cast()
}

/// Extrinsics of a forward-looking stereo pair: camera z along IMU x (rotation ≈ π/2 about y).
pub fn extrinsics<S: Scalar>() -> (SE3<S>, SE3<S>) {
    (
        pose([0.02, -0.01, 0.005], [0.01, 1.57, -0.02]),
        pose([0.03, 0.1, -0.002], [0.012, 1.56, -0.018]),
    )
}

/// `[δp, δφ]` retraction: `p ← p + δp`, `R ← exp(δφ)·R`.
pub fn plus<S: Scalar>(t: &SE3<S>, d: &SVector<S, 6>) -> SE3<S> {
    let dp = Vector3::new(d[0], d[1], d[2]);
    let dphi = Vector3::new(d[3], d[4], d[5]);
    SE3::new(SO3::exp(&dphi) * t.r, t.t + dp)
}

/// Worst column error `|num − ana| / max(1, |ana|)` (in f64) of the central-difference
/// Jacobian of `f` at 0, with step `steps[k]` for column `k`; a zero step asserts a zero
/// analytic column (its norm is the error).
pub fn fd_worst<S: Scalar, const M: usize, const N: usize>(
    f: impl Fn(&SVector<S, N>) -> SVector<S, M>,
    ana: &SMatrix<S, M, N>,
    steps: &[f64; N],
) -> f64 {
    let mut worst = 0.0f64;
    for (k, &h) in steps.iter().enumerate() {
        let a = ana.column(k).map(|x| x.f64());
        if h == 0.0 {
            // a column that must be structurally zero (e.g. unused intrinsics)
            worst = worst.max(a.norm());
            continue;
        }
        let mut d = SVector::<S, N>::zeros();
        d[k] = S::c(h);
        let h_eff = (d[k] + d[k]).f64(); // the step actually taken, after rounding
        let num = (f(&d) - f(&(-d))).map(|x| x.f64()) / h_eff;
        worst = worst.max((num - a).norm() / a.norm().max(1.0));
    }
    worst
}

/// [`fd_worst`] with one step for every column.
pub fn fd_worst_h<S: Scalar, const M: usize, const N: usize>(
    f: impl Fn(&SVector<S, N>) -> SVector<S, M>,
    ana: &SMatrix<S, M, N>,
    h: f64,
) -> f64 {
    fd_worst(f, ana, &[h; N])
}

/// FD step and tolerance of a precision: f64 (1e-6, 1e-6), f32 (1e-2, 1e-2).
pub fn step_tol<S: Scalar>() -> (f64, f64) {
    if S::NAME == "f64" {
        (1e-6, 1e-6)
    } else {
        (1e-2, 1e-2)
    }
}
