//! Reprojection of a landmark hosted in a keyframe camera (Basalt's parametrization): a
//! stereographic bearing `a ∈ R²` in the host camera and the inverse *Euclidean distance* `ρ`,
//! i.e. `p_h = π⁻¹(a) / ρ`. The point in the target camera, in homogeneous scale,
//!
//! ```text
//!   q   = R_i_ch·b + t_i_ch·ρ                     (host IMU frame,   b = π⁻¹(a))
//!   X   = R_w_ih·q + p_w_ih·ρ                     (world)
//!   Y   = X − p_w_it·ρ
//!   p_t = R_ct_i·(R_w_itᵀ·Y − t_i_ct·ρ)           (target camera; = ρ·(true point))
//! ```
//!
//! is projected by the target camera (projection is invariant to the positive scale ρ). The
//! Jacobians w.r.t. `[δp, δφ]` of host and target follow from `X → X + ρδp_h − [R_w_ih q]×δφ_h`
//! and `R_w_itᵀ → R_w_itᵀ·exp(−δφ_t)`; those of the extrinsics (same `[δp, δφ]` convention)
//! from `q → q + ρδp − [R_i_ch b]×δφ` and `R_i_ctᵀ → R_i_ctᵀ·exp(−δφ)`
//! ([`reproject_inv_dist_calib`]).
//!
//! [`reproject_global`] is the filter's counterpart for a world-frame 3-D point. Both use the
//! camera's allocation-free fixed-size Jacobian path.

use camera::Camera;
use geometry::{SE3, SO3, Scalar};
use nalgebra::{Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

/// A landmark hosted in a keyframe camera: stereographic bearing and inverse distance (1/m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InvDistLandmark<S: Scalar> {
    /// Stereographic bearing in the host camera.
    pub dir: Vector2<S>,
    /// Inverse Euclidean distance from the host camera centre, 1/m.
    pub inv_dist: S,
}

impl<S: Scalar> InvDistLandmark<S> {
    /// From a point in the host camera frame.
    pub fn from_point(p_h: &Vector3<S>) -> Self {
        Self {
            dir: camera::stereographic_project(p_h),
            inv_dist: S::one() / p_h.norm(),
        }
    }
    /// The point in the host camera frame.
    pub fn point(&self) -> Vector3<S> {
        camera::stereographic_unproject(&self.dir) / self.inv_dist
    }
}

/// A linearized inverse-distance reprojection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojInvDist<S: Scalar> {
    /// `π(p_t) − z`, pixels.
    pub r: Vector2<S>,
    /// ∂r/∂[δp, δφ] of the host IMU pose.
    pub d_host: SMatrix<S, 2, 6>,
    /// ∂r/∂[δp, δφ] of the target IMU pose.
    pub d_target: SMatrix<S, 2, 6>,
    /// ∂r/∂[a, ρ] of the landmark.
    pub d_lm: SMatrix<S, 2, 3>,
    /// The landmark in the target camera (homogeneous scale ρ·point); its z sign tells
    /// "in front".
    pub p_t: Vector3<S>,
}

/// [`ReprojInvDist`] plus the calibration Jacobians (see [`reproject_inv_dist_calib`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojInvDistCalib<S: Scalar> {
    /// Residual, pose and landmark Jacobians, exactly as [`reproject_inv_dist`] returns them.
    pub base: ReprojInvDist<S>,
    /// ∂r/∂[δp, δφ] of the host camera's extrinsics `T_i_ch`.
    pub d_extr_host: SMatrix<S, 2, 6>,
    /// ∂r/∂[δp, δφ] of the target camera's extrinsics `T_i_ct`.
    pub d_extr_target: SMatrix<S, 2, 6>,
    /// ∂r/∂(target intrinsics); the first `cam_t.n_params()` columns are valid, the rest zero.
    /// The host intrinsics do not enter (the landmark stores a bearing, not a pixel).
    pub d_intr: SMatrix<S, 2, 8>,
}

/// Intermediates of one inverse-distance reprojection, shared by the plain and the
/// calibration variant.
struct InvDistCore<S: Scalar> {
    base: ReprojInvDist<S>,
    /// d uv / d p_t.
    j_p: Matrix2x3<S>,
    /// d uv / d intrinsics (padded to 8).
    j_i: SMatrix<S, 2, 8>,
    /// `R_ct_i·R_w_itᵀ`.
    r_ct_w: Matrix3<S>,
    /// `R_w_ih`.
    r_wh: Matrix3<S>,
    /// `R_i_ch·b`, the bearing rotated into the host IMU frame.
    rb: Vector3<S>,
    /// `R_w_itᵀ·Y − t_i_ct·ρ`, the point in the target IMU frame (scale ρ).
    w: Vector3<S>,
}

#[allow(clippy::too_many_arguments)]
fn inv_dist_core<S: Scalar>(
    lm: &InvDistLandmark<S>,
    t_w_ih: &SE3<S>,
    t_w_it: &SE3<S>,
    t_i_ch: &SE3<S>,
    t_i_ct: &SE3<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
    same_frame: bool,
) -> Option<InvDistCore<S>> {
    let (b, db_da) = camera::stereographic_unproject_with_jacobian(&lm.dir);
    let rho = lm.inv_dist;
    let r_ich = t_i_ch.r.matrix();
    let rb = r_ich * b;
    let q = rb + t_i_ch.t * rho;
    let r_wh = t_w_ih.r.matrix();
    let rq = r_wh * q;
    let x = rq + t_w_ih.t * rho;
    let y = x - t_w_it.t * rho;
    let r_wt_t = t_w_it.r.matrix().transpose();
    let r_ct_i = t_i_ct.r.matrix().transpose();
    let r_ct_w: Matrix3<S> = r_ct_i * r_wt_t;
    let w = r_wt_t * y - t_i_ct.t * rho;
    let p_t = r_ct_w * y - r_ct_i * t_i_ct.t * rho;
    let (uv, j_p, j_i) = cam_t.project_with_jacobians_fixed(&p_t)?;
    let r = uv - z;
    // d p_t / d[a, ρ]
    let dp_da = r_ct_w * r_wh * r_ich * db_da;
    let dp_drho = r_ct_w * (r_wh * t_i_ch.t + t_w_ih.t - t_w_it.t) - r_ct_i * t_i_ct.t;
    let mut d_lm = SMatrix::<S, 2, 3>::zeros();
    d_lm.fixed_view_mut::<2, 2>(0, 0).copy_from(&(j_p * dp_da));
    d_lm.set_column(2, &(j_p * dp_drho));
    let mut d_host = SMatrix::<S, 2, 6>::zeros();
    let mut d_target = SMatrix::<S, 2, 6>::zeros();
    if !same_frame {
        let jw: Matrix2x3<S> = j_p * r_ct_w;
        d_host.fixed_view_mut::<2, 3>(0, 0).copy_from(&(jw * rho));
        d_host
            .fixed_view_mut::<2, 3>(0, 3)
            .copy_from(&(-jw * geometry::SO3::hat(&rq)));
        d_target
            .fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(-jw * rho));
        d_target
            .fixed_view_mut::<2, 3>(0, 3)
            .copy_from(&(jw * geometry::SO3::hat(&y)));
    }
    let ok = all_finite(&r) && all_finite(&d_lm) && all_finite(&d_host) && all_finite(&d_target);
    ok.then_some(InvDistCore {
        base: ReprojInvDist {
            r,
            d_host,
            d_target,
            d_lm,
            p_t,
        },
        j_p,
        j_i,
        r_ct_w,
        r_wh,
        rb,
        w,
    })
}

/// The landmark-independent part of an inverse-distance reprojection from host camera `ch`
/// of IMU pose `T_w_ih` into target camera `ct` of IMU pose `T_w_it` (Basalt computes its
/// relative pose once per host–target pair the same way): with it, a reprojection is
/// `p_t = R_ct_ch·b + t_ct_ch·ρ` and a few 2×3 products per observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InvDistPair<S: Scalar> {
    /// `R_ct_i·R_w_itᵀ`.
    r_ct_w: Matrix3<S>,
    /// `R_w_ih·R_i_ch`.
    r_w_ch: Matrix3<S>,
    /// `R_w_ih·t_i_ch`.
    r_wh_tich: Vector3<S>,
    /// `p_w_ih − p_w_it`.
    dp: Vector3<S>,
    /// `R_ct_w·R_w_ch`, the host-camera to target-camera rotation.
    r_ct_ch: Matrix3<S>,
    /// `R_ct_w·(R_w_ih·t_i_ch + p_w_ih − p_w_it) − R_ct_i·t_i_ct` (= ∂p_t/∂ρ).
    t_ct_ch: Vector3<S>,
}

impl<S: Scalar> Default for InvDistPair<S> {
    fn default() -> Self {
        Self {
            r_ct_w: Matrix3::zeros(),
            r_w_ch: Matrix3::zeros(),
            r_wh_tich: Vector3::zeros(),
            dp: Vector3::zeros(),
            r_ct_ch: Matrix3::zeros(),
            t_ct_ch: Vector3::zeros(),
        }
    }
}

impl<S: Scalar> InvDistPair<S> {
    /// The pair for host IMU pose `t_w_ih`, target IMU pose `t_w_it` and the extrinsics.
    pub fn new(t_w_ih: &SE3<S>, t_w_it: &SE3<S>, t_i_ch: &SE3<S>, t_i_ct: &SE3<S>) -> Self {
        let r_wh = t_w_ih.r.matrix();
        let r_ct_i = t_i_ct.r.matrix().transpose();
        let r_ct_w: Matrix3<S> = r_ct_i * t_w_it.r.matrix().transpose();
        let r_w_ch: Matrix3<S> = r_wh * t_i_ch.r.matrix();
        let r_wh_tich = r_wh * t_i_ch.t;
        let dp = t_w_ih.t - t_w_it.t;
        Self {
            r_ct_w,
            r_w_ch,
            r_wh_tich,
            dp,
            r_ct_ch: r_ct_w * r_w_ch,
            t_ct_ch: r_ct_w * (r_wh_tich + dp) - r_ct_i * t_i_ct.t,
        }
    }
}

/// [`reproject_inv_dist`] over a precomputed [`InvDistPair`]; `pose_jacobians = false` leaves
/// `d_host`, `d_target` zero (same frame, or a caller taking them at first estimates).
pub fn reproject_inv_dist_pair<S: Scalar>(
    lm: &InvDistLandmark<S>,
    pair: &InvDistPair<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
    pose_jacobians: bool,
) -> Option<ReprojInvDist<S>> {
    let (b, p_t, r, j_p, d_lm) = current_part(lm, pair, cam_t, z)?;
    let rho = lm.inv_dist;
    let (d_host, d_target) = if pose_jacobians {
        pose_jacobians_at(&j_p, pair, &b, rho)
    } else {
        (SMatrix::zeros(), SMatrix::zeros())
    };
    let ok = all_finite(&r) && all_finite(&d_lm) && all_finite(&d_host) && all_finite(&d_target);
    ok.then_some(ReprojInvDist {
        r,
        d_host,
        d_target,
        d_lm,
        p_t,
    })
}

/// [`reproject_inv_dist_pair`] with first-estimate pose Jacobians as Basalt forms them
/// (`basalt.md` §2): `∂r/∂ξ_rel` at the current pair `cur` (residual, projection, `p_t`, `ρ`,
/// `d_lm` all current), `∂ξ_rel/∂(host, target)` at the first-estimate pair `lin` (only
/// `R_ct_w` and the host and target IMU origins in the target camera come from it).
/// Evaluating the whole Jacobian at `lin` instead puts the baseline at its first estimate, off
/// by the centimetres the frames moved since they were frozen (mono VIO ATE 0.10 m instead of
/// 0.08 m). Global translations and rotations of the `lin` poses stay null directions (the
/// position blocks are exact negatives), and one projection per observation is saved.
pub fn reproject_inv_dist_pair_fej<S: Scalar>(
    lm: &InvDistLandmark<S>,
    cur: &InvDistPair<S>,
    lin: &InvDistPair<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
) -> Option<ReprojInvDist<S>> {
    let (_, p_t, r, j_p, d_lm) = current_part(lm, cur, cam_t, z)?;
    let rho = lm.inv_dist;
    // ∂p_t/∂ξ at the current point, ∂ξ/∂(host, target) at the first estimates: with the
    // target and host IMU origins in the target camera at the first estimates,
    // e_t = −R_ct_i·t_i_ct and h_t = e_t + R_ct_w·(p_w_ih − p_w_it), and
    // R[a]×Rᵀ = [Ra]×, the blocks equal the exact ones when cur = lin
    let e_t = lin.t_ct_ch - lin.r_ct_w * (lin.r_wh_tich + lin.dp);
    let h_t = e_t + lin.r_ct_w * lin.dp;
    let jw: Matrix2x3<S> = j_p * lin.r_ct_w;
    let jp = jw * rho;
    let mut d_host = SMatrix::<S, 2, 6>::zeros();
    let mut d_target = SMatrix::<S, 2, 6>::zeros();
    d_host.fixed_view_mut::<2, 3>(0, 0).copy_from(&jp);
    d_host
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(j_p * SO3::hat(&(h_t * rho - p_t)) * lin.r_ct_w));
    d_target.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-jp));
    d_target
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(j_p * SO3::hat(&(p_t - e_t * rho)) * lin.r_ct_w));
    let ok = all_finite(&r) && all_finite(&d_lm) && all_finite(&d_host) && all_finite(&d_target);
    ok.then_some(ReprojInvDist {
        r,
        d_host,
        d_target,
        d_lm,
        p_t,
    })
}

/// The landmark's bearing `b`, the point `p_t`, the residual, the camera Jacobian `∂uv/∂p_t`
/// and `d_lm` at `pair`: the part every pair reprojection shares.
#[allow(clippy::type_complexity)]
fn current_part<S: Scalar>(
    lm: &InvDistLandmark<S>,
    pair: &InvDistPair<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
) -> Option<(
    Vector3<S>,
    Vector3<S>,
    Vector2<S>,
    Matrix2x3<S>,
    SMatrix<S, 2, 3>,
)> {
    let (b, db_da) = camera::stereographic_unproject_with_jacobian(&lm.dir);
    let p_t = pair.r_ct_ch * b + pair.t_ct_ch * lm.inv_dist;
    let (uv, j_p, _) = cam_t.project_with_jacobians_fixed(&p_t)?;
    let mut d_lm = SMatrix::<S, 2, 3>::zeros();
    d_lm.fixed_view_mut::<2, 2>(0, 0)
        .copy_from(&(j_p * (pair.r_ct_ch * db_da)));
    d_lm.set_column(2, &(j_p * pair.t_ct_ch));
    Some((b, p_t, uv - z, j_p, d_lm))
}

/// `∂r/∂[δp, δφ]` of host and target for camera Jacobian `j_p`, the pair's geometry and the
/// landmark `(b, ρ)`: `X → X + ρδp_h − [R_w_ih q]×δφ_h`, `Y = X − p_w_it ρ`,
/// `R_w_itᵀ → R_w_itᵀ·exp(−δφ_t)`. The position blocks are exact negatives of each other.
fn pose_jacobians_at<S: Scalar>(
    j_p: &Matrix2x3<S>,
    pair: &InvDistPair<S>,
    b: &Vector3<S>,
    rho: S,
) -> (SMatrix<S, 2, 6>, SMatrix<S, 2, 6>) {
    let jw: Matrix2x3<S> = j_p * pair.r_ct_w;
    let rq = pair.r_w_ch * b + pair.r_wh_tich * rho;
    let y = rq + pair.dp * rho;
    let jp = jw * rho;
    let mut d_host = SMatrix::<S, 2, 6>::zeros();
    let mut d_target = SMatrix::<S, 2, 6>::zeros();
    d_host.fixed_view_mut::<2, 3>(0, 0).copy_from(&jp);
    d_host
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(-jw * SO3::hat(&rq)));
    d_target.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-jp));
    d_target
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(jw * SO3::hat(&y)));
    (d_host, d_target)
}

/// The residual `π(p_t) − z` and `p_t` over a precomputed [`InvDistPair`], without any
/// Jacobian (cost evaluation and outlier tests).
pub fn reproject_inv_dist_pair_residual<S: Scalar>(
    lm: &InvDistLandmark<S>,
    pair: &InvDistPair<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
) -> Option<(Vector2<S>, Vector3<S>)> {
    let b = camera::stereographic_unproject(&lm.dir);
    let p_t = pair.r_ct_ch * b + pair.t_ct_ch * lm.inv_dist;
    let r = cam_t.project(&p_t)? - z;
    all_finite(&r).then_some((r, p_t))
}

/// Reprojects `lm` (hosted in camera `ch` of IMU pose `t_w_ih`) into camera `ct` of IMU pose
/// `t_w_it`, observed at pixel `z`. `t_i_ch`, `t_i_ct` are the extrinsics. Returns `None` when
/// the projection is invalid (behind the camera, outside the model's domain). With
/// `same_frame` the pose Jacobians are returned as exact zeros (host and target columns are
/// the same slot and cancel analytically). The pose position Jacobians of host and target are
/// exact negatives of each other, so a global translation stays an exact null direction in any
/// precision.
#[allow(clippy::too_many_arguments)]
pub fn reproject_inv_dist<S: Scalar>(
    lm: &InvDistLandmark<S>,
    t_w_ih: &SE3<S>,
    t_w_it: &SE3<S>,
    t_i_ch: &SE3<S>,
    t_i_ct: &SE3<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
    same_frame: bool,
) -> Option<ReprojInvDist<S>> {
    let pair = InvDistPair::new(t_w_ih, t_w_it, t_i_ch, t_i_ct);
    reproject_inv_dist_pair(lm, &pair, cam_t, z, !same_frame)
}

/// The residual `π(p_t) − z` and `p_t` of [`reproject_inv_dist`] without any Jacobian.
pub fn reproject_inv_dist_residual<S: Scalar>(
    lm: &InvDistLandmark<S>,
    t_w_ih: &SE3<S>,
    t_w_it: &SE3<S>,
    t_i_ch: &SE3<S>,
    t_i_ct: &SE3<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
) -> Option<(Vector2<S>, Vector3<S>)> {
    let pair = InvDistPair::new(t_w_ih, t_w_it, t_i_ch, t_i_ct);
    reproject_inv_dist_pair_residual(lm, &pair, cam_t, z)
}

/// [`reproject_inv_dist`] with the Jacobians w.r.t. the extrinsics of both cameras
/// (`[δp, δφ]`, `t_i_c ← t_i_c + δp`, `R_i_c ← exp(δφ)·R_i_c`) and the target intrinsics,
/// for online calibration. The landmark stays fixed in the host *camera* frame, so moving
/// `T_i_ch` moves the point.
///
/// When host and target camera are the same physical camera (observed from two frames),
/// `d_extr_host` and `d_extr_target` belong to the same parameter and the caller sums them;
/// if in addition `same_frame`, that sum is zero (the host observation does not constrain its
/// own extrinsics).
#[allow(clippy::too_many_arguments)]
pub fn reproject_inv_dist_calib<S: Scalar>(
    lm: &InvDistLandmark<S>,
    t_w_ih: &SE3<S>,
    t_w_it: &SE3<S>,
    t_i_ch: &SE3<S>,
    t_i_ct: &SE3<S>,
    cam_t: &Camera<S>,
    z: &Vector2<S>,
    same_frame: bool,
) -> Option<ReprojInvDistCalib<S>> {
    let c = inv_dist_core(lm, t_w_ih, t_w_it, t_i_ch, t_i_ct, cam_t, z, same_frame)?;
    let rho = lm.inv_dist;
    // host: q → q + ρ·δp − [R_i_ch b]ₓ·δφ, carried to p_t by R_ct_w·R_w_ih
    let jh: Matrix2x3<S> = c.j_p * c.r_ct_w * c.r_wh;
    let mut d_extr_host = SMatrix::<S, 2, 6>::zeros();
    d_extr_host
        .fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(jh * rho));
    d_extr_host
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(-jh * SO3::hat(&c.rb)));
    // target: p_t = R_i_ctᵀ·(w' − δp·ρ) with R_i_ctᵀ → R_i_ctᵀ·exp(−δφ)
    let jt: Matrix2x3<S> = c.j_p * t_i_ct.r.matrix().transpose();
    let mut d_extr_target = SMatrix::<S, 2, 6>::zeros();
    d_extr_target
        .fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(-jt * rho));
    d_extr_target
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(jt * SO3::hat(&c.w)));
    let ok = all_finite(&d_extr_host) && all_finite(&d_extr_target) && all_finite(&c.j_i);
    ok.then_some(ReprojInvDistCalib {
        base: c.base,
        d_extr_host,
        d_extr_target,
        d_intr: c.j_i,
    })
}

/// A linearized reprojection of a global 3-D landmark (see [`reproject_global`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojGlobal<S: Scalar> {
    /// `π(p_c) − z`, pixels.
    pub r: Vector2<S>,
    /// ∂r/∂[δp, δφ] of the IMU pose `T_w_i`.
    pub d_pose: SMatrix<S, 2, 6>,
    /// ∂r/∂p_w of the landmark.
    pub d_point: SMatrix<S, 2, 3>,
    /// ∂r/∂[δp, δφ] of the extrinsics `T_i_c`.
    pub d_extr: SMatrix<S, 2, 6>,
    /// ∂r/∂intrinsics; the first `cam.n_params()` columns are valid, the rest zero.
    pub d_intr: SMatrix<S, 2, 8>,
    /// The landmark in the camera frame, `T_i_c⁻¹·T_w_i⁻¹·p_w`, m.
    pub p_c: Vector3<S>,
}

/// Reprojects the world point `p_w` into camera `T_i_c` of IMU pose `T_w_i`, observed at `z`
/// (the MSCKF / SLAM-feature measurement). Allocation-free. With `d = p_w − p_w_i`,
/// `e = R_w_iᵀd − t_i_c`, `p_c = R_i_cᵀe`:
/// `∂p_c/∂[δp, δφ]_pose = R_i_cᵀR_w_iᵀ·[−I, [d]ₓ]`, `∂p_c/∂p_w = R_i_cᵀR_w_iᵀ`,
/// `∂p_c/∂[δp, δφ]_extr = R_i_cᵀ·[−I, [e]ₓ]`. `None` when the projection is invalid.
pub fn reproject_global<S: Scalar>(
    p_w: &Vector3<S>,
    t_w_i: &SE3<S>,
    t_i_c: &SE3<S>,
    cam: &Camera<S>,
    z: &Vector2<S>,
) -> Option<ReprojGlobal<S>> {
    let r_wi_t = t_w_i.r.matrix().transpose();
    let r_ci = t_i_c.r.matrix().transpose();
    let d = p_w - t_w_i.t;
    let e = r_wi_t * d - t_i_c.t;
    let p_c = r_ci * e;
    let (uv, j_p, d_intr) = cam.project_with_jacobians_fixed(&p_c)?;
    let r = uv - z;
    let jc: Matrix2x3<S> = j_p * r_ci;
    let d_point: Matrix2x3<S> = jc * r_wi_t;
    let mut d_pose = SMatrix::<S, 2, 6>::zeros();
    d_pose.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-d_point));
    d_pose
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(d_point * SO3::hat(&d)));
    let mut d_extr = SMatrix::<S, 2, 6>::zeros();
    d_extr.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-jc));
    d_extr
        .fixed_view_mut::<2, 3>(0, 3)
        .copy_from(&(jc * SO3::hat(&e)));
    let ok = all_finite(&r)
        && all_finite(&d_pose)
        && all_finite(&d_point)
        && all_finite(&d_extr)
        && all_finite(&d_intr);
    ok.then_some(ReprojGlobal {
        r,
        d_pose,
        d_point,
        d_extr,
        d_intr,
        p_c,
    })
}

#[inline]
fn all_finite<S: Scalar, const R: usize, const C: usize>(m: &SMatrix<S, R, C>) -> bool {
    m.iter().all(|v| v.finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use camera::CameraModelKind;
    use geometry::SO3;
    use nalgebra::SVector;

    fn cam<S: Scalar>() -> Camera<S> {
        Camera::<f64>::from_params(
            CameraModelKind::PinholeRadtan,
            &[458.0, 457.0, 367.0, 248.0, -0.28, 0.07, 0.0002, 1.8e-5],
        )
        .unwrap()
        .cast()
    }

    fn pose<S: Scalar>(t: [f64; 3], w: [f64; 3]) -> SE3<S> {
        SE3::new(
            SO3::exp(&Vector3::new(w[0], w[1], w[2])),
            Vector3::new(t[0], t[1], t[2]),
        )
        .cast()
    }

    fn plus<S: Scalar>(t: &SE3<S>, d: &SVector<S, 6>) -> SE3<S> {
        let dp = Vector3::new(d[0], d[1], d[2]);
        let dphi = Vector3::new(d[3], d[4], d[5]);
        SE3::new(SO3::exp(&dphi) * t.r, t.t + dp)
    }

    /// Central differences of the three Jacobians, relative error scaled to the precision.
    fn check<S: Scalar>(tol: f64, h: f64) {
        let c = cam::<S>();
        let t_i_c0 = pose::<S>([0.02, -0.01, 0.005], [0.01, 1.57, -0.02]);
        let t_i_c1 = pose::<S>([0.03, 0.1, -0.002], [0.012, 1.56, -0.018]);
        let t_w_h = pose::<S>([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]);
        let t_w_t = pose::<S>([1.2, 2.1, 0.45], [0.12, 0.18, -0.25]);
        let p_w = Vector3::new(6.0, 2.5, 1.0);
        // a landmark in front of the host camera cam0
        let t_w_c0 = t_w_h * t_i_c0;
        let p_h = t_w_c0.inverse().act(&p_w.map(S::c));
        let lm = InvDistLandmark::from_point(&p_h);
        let z = Vector2::new(S::c(300.0), S::c(200.0));
        let f = |lm: &InvDistLandmark<S>, h: &SE3<S>, t: &SE3<S>| {
            reproject_inv_dist(lm, h, t, &t_i_c0, &t_i_c1, &c, &z, false)
                .unwrap()
                .r
        };
        let base =
            reproject_inv_dist(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &c, &z, false).unwrap();
        // the pair path equals the independent implementation of the calibration variant
        let calib =
            reproject_inv_dist_calib(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &c, &z, false).unwrap();
        let tol_eq = 1e3 * S::EPSILON.f64();
        assert!(rel(&calib.base.r, &base.r) < tol_eq);
        for k in 0..6 {
            let (a, b) = (calib.base.d_host.column(k), base.d_host.column(k));
            assert!(rel(&a.into_owned(), &b.into_owned()) < tol_eq, "d_host {k}");
            let (a, b) = (calib.base.d_target.column(k), base.d_target.column(k));
            assert!(
                rel(&a.into_owned(), &b.into_owned()) < tol_eq,
                "d_target {k}"
            );
        }
        for k in 0..3 {
            let (a, b) = (calib.base.d_lm.column(k), base.d_lm.column(k));
            assert!(rel(&a.into_owned(), &b.into_owned()) < tol_eq, "d_lm {k}");
        }
        // with the first estimates equal to the current poses the FEJ form is the plain one
        let pair = InvDistPair::new(&t_w_h, &t_w_t, &t_i_c0, &t_i_c1);
        let fej = reproject_inv_dist_pair_fej(&lm, &pair, &pair, &c, &z).unwrap();
        assert_eq!((fej.r, fej.d_lm, fej.p_t), (base.r, base.d_lm, base.p_t));
        for k in 0..6 {
            let (a, b) = (fej.d_host.column(k), base.d_host.column(k));
            assert!(
                rel(&a.into_owned(), &b.into_owned()) < tol_eq,
                "FEJ d_host {k}"
            );
            let (a, b) = (fej.d_target.column(k), base.d_target.column(k));
            assert!(
                rel(&a.into_owned(), &b.into_owned()) < tol_eq,
                "FEJ d_target {k}"
            );
        }
        // the residual-only path gives the same residual and point
        let (r_only, p_only) =
            reproject_inv_dist_residual(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &c, &z).unwrap();
        assert!(
            rel(&r_only, &base.r) < 1e3 * S::EPSILON.f64(),
            "{r_only} vs {}",
            base.r
        );
        assert!((p_only - base.p_t).norm().f64() < 1e3 * S::EPSILON.f64() * base.p_t.norm().f64());
        // the point is the same as transforming p_w directly
        let t_w_c1 = t_w_t * t_i_c1;
        let direct = c.project(&t_w_c1.inverse().act(&p_w.map(S::c))).unwrap() - z;
        assert!(
            (direct - base.r).norm().f64() < tol * 1e3,
            "{direct} vs {}",
            base.r
        );
        let hs = S::c(h);
        let mut worst = 0.0f64;
        for k in 0..6 {
            let mut d = SVector::<S, 6>::zeros();
            d[k] = hs;
            let num_h = (f(&lm, &plus(&t_w_h, &d), &t_w_t) - f(&lm, &plus(&t_w_h, &(-d)), &t_w_t))
                / (S::c(2.0) * hs);
            let num_t = (f(&lm, &t_w_h, &plus(&t_w_t, &d)) - f(&lm, &t_w_h, &plus(&t_w_t, &(-d))))
                / (S::c(2.0) * hs);
            worst = worst.max(rel(&num_h, &base.d_host.column(k).into_owned()));
            worst = worst.max(rel(&num_t, &base.d_target.column(k).into_owned()));
        }
        for k in 0..3 {
            let mut lp = lm;
            let mut lmn = lm;
            if k < 2 {
                lp.dir[k] += hs * S::c(0.1);
                lmn.dir[k] -= hs * S::c(0.1);
            } else {
                lp.inv_dist += hs * S::c(0.1);
                lmn.inv_dist -= hs * S::c(0.1);
            }
            let num = (f(&lp, &t_w_h, &t_w_t) - f(&lmn, &t_w_h, &t_w_t)) / (S::c(0.2) * hs);
            worst = worst.max(rel(&num, &base.d_lm.column(k).into_owned()));
        }
        assert!(
            worst < tol,
            "{}: worst relative Jacobian error {worst:e}",
            S::NAME
        );
    }

    fn rel<S: Scalar>(a: &Vector2<S>, b: &Vector2<S>) -> f64 {
        let d = (a - b).norm().f64();
        d / (1.0 + b.norm().f64())
    }

    #[test]
    fn inv_dist_jacobians_f64() {
        check::<f64>(1e-6, 1e-6);
    }

    #[test]
    fn inv_dist_jacobians_f32() {
        check::<f32>(3e-2, 1e-2);
    }

    /// The FEJ Jacobians annihilate the global gauge directions at the first estimates
    /// (translation exactly, rotation to rounding) whatever the current poses.
    #[test]
    fn fej_jacobians_keep_the_gauge_null_space() {
        let c = cam::<f64>();
        let t_i_c0 = pose::<f64>([0.02, -0.01, 0.005], [0.01, 1.57, -0.02]);
        let t_i_c1 = pose::<f64>([0.03, 0.1, -0.002], [0.012, 1.56, -0.018]);
        let (h_lin, t_lin) = (
            pose::<f64>([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]),
            pose::<f64>([1.2, 2.1, 0.45], [0.12, 0.18, -0.25]),
        );
        let (h_cur, t_cur) = (
            pose::<f64>([1.02, 1.97, 0.52], [0.11, 0.19, -0.31]),
            pose::<f64>([1.21, 2.13, 0.44], [0.125, 0.17, -0.26]),
        );
        let p_h = (h_cur * t_i_c0).inverse().act(&Vector3::new(6.0, 2.5, 1.0));
        let lm = InvDistLandmark::from_point(&p_h);
        let z = Vector2::new(300.0, 200.0);
        let cur = InvDistPair::new(&h_cur, &t_cur, &t_i_c0, &t_i_c1);
        let lin = InvDistPair::new(&h_lin, &t_lin, &t_i_c0, &t_i_c1);
        let f = reproject_inv_dist_pair_fej(&lm, &cur, &lin, &c, &z).unwrap();
        for k in 0..3 {
            // translation: exact
            let s = f.d_host.column(k) + f.d_target.column(k);
            assert_eq!(s, Vector2::zeros(), "translation {k}");
            // rotation about world axis k: δφ = a, δp = a × p (first estimates)
            let mut a = Vector3::zeros();
            a[k] = 1.0;
            let dir = |p: &Vector3<f64>| {
                let dp = a.cross(p);
                SVector::<f64, 6>::new(dp.x, dp.y, dp.z, a.x, a.y, a.z)
            };
            let s = f.d_host * dir(&h_lin.t) + f.d_target * dir(&t_lin.t);
            assert!(s.norm() < 1e-9 * f.d_host.norm(), "rotation {k}: {s}");
        }
        // the gauge is not a null direction of the current-point Jacobians (the test can fail)
        let plain = reproject_inv_dist_pair(&lm, &cur, &c, &z, true).unwrap();
        let mut a = Vector3::zeros();
        a[2] = 1.0;
        let dir = |p: &Vector3<f64>| {
            let dp = a.cross(p);
            SVector::<f64, 6>::new(dp.x, dp.y, dp.z, a.x, a.y, a.z)
        };
        let s = plain.d_host * dir(&h_lin.t) + plain.d_target * dir(&t_lin.t);
        assert!(s.norm() > 1e-6 * plain.d_host.norm());
    }

    #[test]
    fn same_frame_pose_jacobians_cancel() {
        // host = target frame, different cameras: the analytic host and target Jacobians
        // (computed as separate frames) sum to zero, so the zero shortcut is exact.
        let c = cam::<f64>();
        let t_i_c0 = pose::<f64>([0.02, -0.01, 0.005], [0.01, 1.57, -0.02]);
        let t_i_c1 = pose::<f64>([0.03, 0.1, -0.002], [0.012, 1.56, -0.018]);
        let t_w = pose::<f64>([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]);
        let lm = InvDistLandmark::from_point(&Vector3::new(0.3, -0.2, 4.0));
        let z = Vector2::new(300.0, 200.0);
        let a = reproject_inv_dist(&lm, &t_w, &t_w, &t_i_c0, &t_i_c1, &c, &z, false).unwrap();
        let s = a.d_host + a.d_target;
        assert!(s.norm() < 1e-9 * a.d_host.norm(), "{s}");
        let b = reproject_inv_dist(&lm, &t_w, &t_w, &t_i_c0, &t_i_c1, &c, &z, true).unwrap();
        assert_eq!(b.d_host, SMatrix::<f64, 2, 6>::zeros());
        assert!((a.r - b.r).norm() < 1e-12);
    }
}
