//! Shared test fixtures: one real calibration per camera model, poses, the `[δp, δφ]`
//! retraction, and a central-difference Jacobian checker.

use camera::{Camera, CameraModelKind};
use geometry::{SE3, SO3, Scalar};
use nalgebra::{SMatrix, SVector, Vector3};

/// One real calibration per model (the shared fixtures): label, camera, image width, height.
pub fn cameras<S: Scalar>() -> Vec<(&'static str, Camera<S>, f64, f64)> {
    use shared_data::cameras::{EUROC_CAM0_DS, EUROC_CAM0_EUCM, EUROC_CAM0_RADTAN, TUMVI_CAM0_KB4};
    [
        EUROC_CAM0_RADTAN,
        TUMVI_CAM0_KB4,
        EUROC_CAM0_DS,
        EUROC_CAM0_EUCM,
    ]
    .iter()
    .map(|c| {
        let kind = CameraModelKind::from_name(c.model).expect("fixture model name");
        let cam = Camera::<f64>::from_params(kind, c.params).unwrap().cast();
        (c.label, cam, f64::from(c.width), f64::from(c.height))
    })
    .collect()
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
