//! Dynamic VIO initialization: a platform moving from the start.
//!
//! The linear method of Dong-Si & Mourikis (ICRA 2012), as OpenVINS's `DynamicInitializer`
//! uses it (anchors/openvins.md §6): over a window of frames the gyro (bias fixed, zero by
//! default) gives the rotations `R_k = R_{I0→Ik}` and the preintegrated deltas `α_k, β_k`
//! ([`imu::Preintegration`], composed frame to frame). In the first IMU frame `I0`, with
//! `t_k` the time since the first frame, the IMU position is `p_k = v0 t_k + ½ g t_k² + α_k`,
//! so every bearing `b` (unit, camera `c`, [`camera::Camera::unproject`], any model) of a
//! feature at `p_f` gives two equations linear in `[p_f; v0; g]`: with `E` a basis of `b⊥`
//! and `(R_ic, p_ic)` = `T_i_c`,
//!
//! `Eᵀ R_icᵀ R_kᵀ (p_f − v0 t_k − ½ g t_k²) = Eᵀ R_icᵀ (R_kᵀ α_k + p_ic)`.
//!
//! Each feature's 3 columns are eliminated by its own orthogonal projection (nullspace of its
//! rows, no triangulation), leaving a 6×6 normal system in `[v0; g]`; `v0` is eliminated too and
//! `g` solves the constrained problem `min gᵀDg − 2dᵀg` s.t. `|g| = gravity`: with `D = QΛQᵀ`,
//! `e = Qᵀd`, `g = Q(Λ − λI)⁻¹e` where λ < Λ_min is the root of the secular equation
//! `Σ e_i²/(Λ_i − λ)² = |g|²` (monotone there: bisection). The rows are reweighted once by the
//! inverse depths of the first solution (the algebraic error becomes angular); then a few
//! Gauss–Newton steps on the angular bearing errors over `[v0; g on the sphere; p_f]`
//! (rotations and IMU deltas fixed) remove the errors-in-variables bias of the algebraic
//! rows (monocular, 1 px: 1.6° → 0.04° of gravity direction in the tests). Quality checks
//! refuse degenerate windows (too little parallax, too few features, bad conditioning, the
//! unconstrained |g| off). Left out: gyro/accelerometer bias estimation (both zero, as
//! OpenVINS's `init_dyn_bias_*` defaults), robust weights, a covariance for the back end.

// `!(x > 0)` is deliberate: true for NaN, which must count as a refusal.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::init::rotation_between;
use camera::Camera;
use geometry::{SE3, SO3};
use imu::{ImuNoise, NavState, Preintegration};
use measurement::{FeatureFrame, ImuSample};
use nalgebra::{DMatrix, Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};

/// Dynamic-initialization parameters (`[init.dynamic]` in a run configuration).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicInitConfig {
    /// Try dynamic initialization when static initialization refuses because of motion.
    pub enabled: bool,
    /// Window of frames, s (OpenVINS `init_window_time`: 2 s on EuRoC, sqrtVINS less).
    pub window_s: f64,
    /// Frames of the window used (evenly spaced in time, first and last included).
    pub max_frames: usize,
    /// At most this many features (the longest tracks) enter the linear system.
    pub max_features: usize,
    /// At least this many features with parallax.
    pub min_features: usize,
    /// Mean rotation-compensated parallax of the features between the first and the last frame
    /// of the window at least this, degrees (camera motion, not only rotation).
    pub min_parallax_deg: f64,
    /// Per feature: the ratio of the smallest to the largest singular value of its rows at
    /// least this (its own triangulation angle, roughly in radians).
    pub min_feature_conditioning: f64,
    /// The reduced 6×6 system in `[v0; g]`: reciprocal condition number at least this.
    pub min_rec_cond: f64,
    /// The unconstrained solution's |g| within this of the gravity magnitude, m/s².
    pub max_gravity_error: f64,
    /// Gauss–Newton iterations refining `[v0; g on the sphere; features]` on the angular
    /// bearing error (rotations and IMU deltas fixed); 0: the linear solution alone.
    pub refine_iters: usize,
}

impl Default for DynamicInitConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: 1.0,
            max_frames: 10,
            max_features: 150,
            min_features: 20,
            min_parallax_deg: 1.0,
            min_feature_conditioning: 0.01,
            min_rec_cond: 1e-9,
            max_gravity_error: 1.5,
            refine_iters: 5,
        }
    }
}

/// The cameras the initializer unprojects with: models and `T_i_c` (f64 whatever the back end's
/// precision), and the gravity magnitude the back end uses.
#[derive(Clone, Debug, PartialEq)]
pub struct InitRig {
    /// Camera models, cam0 first.
    pub cams: Vec<Camera<f64>>,
    /// `T_i_c` per camera.
    pub t_i_c: Vec<SE3<f64>>,
    /// Gravity magnitude, m/s².
    pub gravity: f64,
}

/// One buffered frame: unit bearings per observation and the preintegration from the previous
/// buffered frame.
#[derive(Clone, Debug)]
struct BufFrame {
    t_ns: i64,
    /// (feature id, camera, unit bearing in the camera).
    obs: Vec<(u64, usize, Vector3<f64>)>,
    /// From the previous frame of the buffer to this one (`None` for the first).
    pre: Option<Preintegration<f64>>,
}

/// A dynamic initialization's result and figures (for the report line and tests).
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicSolution {
    /// The state at the last frame of the window (world: gravity along −z, the first frame's
    /// yaw the minimal rotation of the gravity direction, the first frame at the origin).
    pub state: NavState<f64>,
    /// Gravity in the first IMU frame, m/s².
    pub g_i0: Vector3<f64>,
    /// Velocity of the first IMU frame in the first IMU frame, m/s.
    pub v_i0: Vector3<f64>,
    /// Frames used.
    pub frames: usize,
    /// Features used.
    pub features: usize,
    /// Window length, s.
    pub span_s: f64,
    /// |unconstrained g| − gravity, m/s².
    pub gravity_error: f64,
    /// Mean parallax, degrees.
    pub parallax_deg: f64,
    /// Reciprocal condition number of the reduced system.
    pub rec_cond: f64,
    /// RMS angular residual after the refinement, rad (`None`: not refined).
    pub refined_rms_rad: Option<f64>,
}

/// The frame buffer of dynamic initialization.
#[derive(Clone, Debug, Default)]
pub struct DynamicBuffer {
    frames: VecDeque<BufFrame>,
}

impl DynamicBuffer {
    /// Drops every frame.
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// Number of buffered frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Adds the frame at IMU time `t_ns` (bearings from `rig`) and preintegrates from the
    /// previous one with `imu` (zero biases). A frame not after the previous one, or IMU not
    /// covering the interval, restarts the buffer. Frames older than the window are dropped.
    pub fn push(
        &mut self,
        imu: &[ImuSample],
        t_ns: i64,
        frame: &FeatureFrame,
        rig: &InitRig,
        cfg: &DynamicInitConfig,
    ) {
        let mut obs = Vec::new();
        for (ci, cam_obs) in frame.cams.iter().enumerate().take(rig.cams.len()) {
            for o in cam_obs {
                let uv = Vector2::new(o.uv[0], o.uv[1]);
                if let Some(b) = rig.cams[ci].unproject(&uv)
                    && b.iter().all(|v| v.is_finite())
                {
                    obs.push((o.id, ci, b.normalize()));
                }
            }
        }
        let pre = match self.frames.back() {
            Some(prev) if prev.t_ns < t_ns => preintegrate(imu, prev.t_ns, t_ns),
            _ => None,
        };
        if pre.is_none() {
            self.frames.clear();
        }
        self.frames.push_back(BufFrame { t_ns, obs, pre });
        let w_ns = (cfg.window_s * 1e9) as i64;
        while self.frames.len() > 2 && self.frames[1].t_ns <= t_ns - w_ns {
            self.frames.pop_front();
        }
    }

    /// Solves over the buffered window (see the module doc); `Err` says why not.
    pub fn solve(&self, rig: &InitRig, cfg: &DynamicInitConfig) -> Result<DynamicSolution, String> {
        let (Some(first), Some(last)) = (self.frames.front(), self.frames.back()) else {
            return Err("dynamic: no frames yet".into());
        };
        let span_s = (last.t_ns - first.t_ns) as f64 * 1e-9;
        if self.frames.len() < 3 || !(span_s >= 0.9 * cfg.window_s) {
            return Err(format!(
                "dynamic: {span_s:.2} s of frames (window {:.2} s)",
                cfg.window_s
            ));
        }
        // frames: evenly spaced in time, first and last included; poses from composed deltas
        let n = self.frames.len();
        let m = cfg.max_frames.clamp(2, n);
        let mut pick: Vec<usize> = (0..m)
            .map(|j| {
                let t = first.t_ns
                    + ((last.t_ns - first.t_ns) as f64 * j as f64 / (m - 1) as f64) as i64;
                self.frames.partition_point(|f| f.t_ns < t).min(n - 1)
            })
            .collect();
        pick.dedup();
        let mut poses = Vec::with_capacity(n); // (t_k s, R_k, α_k, β_k) per buffered frame
        let (mut r, mut a, mut b) = (SO3::identity(), Vector3::zeros(), Vector3::zeros());
        for (k, f) in self.frames.iter().enumerate() {
            if k > 0 {
                let Some(pre) = f.pre.as_ref() else {
                    return Err("dynamic: missing IMU between frames".into());
                };
                let d = pre.delta();
                let dt = pre.dt();
                a += b * dt + r.act(&d.p);
                b += r.act(&d.v);
                r = r * d.r;
            }
            poses.push(((f.t_ns - first.t_ns) as f64 * 1e-9, r, a, b));
        }
        let sel: Vec<(usize, &BufFrame)> = pick.iter().map(|&k| (k, &self.frames[k])).collect();
        // features observed in at least two of the chosen frames, longest tracks first
        let mut tracks: BTreeMap<u64, Track> = BTreeMap::new();
        for &(k, f) in &sel {
            for &(id, c, bearing) in &f.obs {
                tracks.entry(id).or_default().push((k, c, bearing));
            }
        }
        let mut feats: Vec<(u64, Track)> = tracks
            .into_iter()
            .filter(|(_, o)| {
                let mut ks: Vec<usize> = o.iter().map(|x| x.0).collect();
                ks.dedup();
                ks.len() >= 2
            })
            .collect();
        feats.sort_by_key(|(id, o)| (std::cmp::Reverse(o.len()), *id));
        feats.truncate(cfg.max_features);
        // parallax: cam0..n bearings of the first and last chosen frame, rotation compensated
        let (k0, k1) = (pick[0], *pick.last().unwrap_or(&0));
        let mut par = Vec::new();
        for (_, o) in &feats {
            let f0 = o.iter().find(|x| x.0 == k0);
            let f1 = o
                .iter()
                .find(|x| x.0 == k1 && f0.is_some_and(|f| f.1 == x.1));
            if let (Some(f0), Some(f1)) = (f0, f1) {
                let rc = rig.t_i_c[f0.1].r;
                let w0 = poses[k0].1.act(&rc.act(&f0.2));
                let w1 = poses[k1].1.act(&rc.act(&f1.2));
                par.push(w0.cross(&w1).norm().atan2(w0.dot(&w1)));
            }
        }
        let parallax_deg = if par.is_empty() {
            0.0
        } else {
            par.iter().sum::<f64>() / par.len() as f64 * 180.0 / std::f64::consts::PI
        };
        if parallax_deg < cfg.min_parallax_deg {
            return Err(format!(
                "dynamic: mean parallax {parallax_deg:.2}° over {} features (min {}°)",
                par.len(),
                cfg.min_parallax_deg
            ));
        }
        // two passes: unit weights, then the inverse depths of the first solution
        let first_pass = linear_solve(&feats, &poses, rig, cfg, None)?;
        let mut sol = linear_solve(&feats, &poses, rig, cfg, Some(&first_pass))?;
        if sol.n_feat < cfg.min_features {
            return Err(format!(
                "dynamic: {} features with parallax (min {})",
                sol.n_feat, cfg.min_features
            ));
        }
        if sol.rec_cond < cfg.min_rec_cond {
            return Err(format!(
                "dynamic: ill-conditioned system (reciprocal condition {:.1e}, min {:.1e})",
                sol.rec_cond, cfg.min_rec_cond
            ));
        }
        let gravity_error = sol.g_free_norm - rig.gravity;
        if !(gravity_error.abs() <= cfg.max_gravity_error) {
            return Err(format!(
                "dynamic: unconstrained |g| {:.2} m/s² (gravity {:.2}, max error {})",
                sol.g_free_norm, rig.gravity, cfg.max_gravity_error
            ));
        }
        let refined = if cfg.refine_iters > 0 {
            refine(&feats, &poses, rig, &mut sol, cfg.refine_iters)
        } else {
            None
        };
        let (g, v0) = (sol.g, sol.v0);
        let (t_k, r_k, a_k, b_k) = poses[n - 1];
        let r_w0 = rotation_between(&(-g).normalize(), &Vector3::z());
        let p_k = v0 * t_k + g * (0.5 * t_k * t_k) + a_k;
        let v_k = v0 + g * t_k + b_k;
        let state = NavState {
            t_ns: last.t_ns,
            t_w_i: SE3::new(r_w0 * r_k, r_w0.act(&p_k)),
            vel_w: r_w0.act(&v_k),
            bias_gyro: Vector3::zeros(),
            bias_accel: Vector3::zeros(),
        };
        if !state
            .t_w_i
            .t
            .iter()
            .chain(state.vel_w.iter())
            .all(|v| v.is_finite())
        {
            return Err("dynamic: non-finite solution".into());
        }
        Ok(DynamicSolution {
            state,
            g_i0: g,
            v_i0: v0,
            frames: pick.len(),
            features: sol.n_feat,
            span_s,
            gravity_error,
            parallax_deg,
            rec_cond: sol.rec_cond,
            refined_rms_rad: refined,
        })
    }
}

/// Preintegration over `[t0, t1]` at zero biases; the tail past the last sample (at most a
/// sample period by the back-end contract) holds the last sample. `None` when not covered.
fn preintegrate(imu: &[ImuSample], t0: i64, t1: i64) -> Option<Preintegration<f64>> {
    let lo = imu.partition_point(|s| s.t_ns <= t0).checked_sub(1)?;
    let mut win: Vec<ImuSample> = imu[lo..].to_vec();
    let l = *win.last()?;
    if l.t_ns < t1 {
        if t1 - l.t_ns > 50_000_000 {
            return None;
        }
        win.push(ImuSample { t_ns: t1, ..l });
    }
    // the noise densities do not enter the delta
    let noise = ImuNoise::SIM_DEFAULT;
    Preintegration::integrate(&win, t0, t1, Vector3::zeros(), Vector3::zeros(), &noise).ok()
}

struct LinearSolution {
    g: Vector3<f64>,
    v0: Vector3<f64>,
    g_free_norm: f64,
    rec_cond: f64,
    n_feat: usize,
    /// Per feature: its position in I0 (`None`: rejected), for the depth weights.
    p_f: Vec<Option<Vector3<f64>>>,
}

/// An orthonormal basis of the plane orthogonal to unit `b` (2 columns).
fn tangent_basis(b: &Vector3<f64>) -> SMatrix<f64, 3, 2> {
    let a = if b.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = b.cross(&a).normalize();
    let e2 = b.cross(&e1);
    SMatrix::<f64, 3, 2>::from_columns(&[e1, e2])
}

type Track = Vec<(usize, usize, Vector3<f64>)>;

fn linear_solve(
    feats: &[(u64, Track)],
    poses: &[Pose],
    rig: &InitRig,
    cfg: &DynamicInitConfig,
    prev: Option<&LinearSolution>,
) -> Result<LinearSolution, String> {
    let mut g7 = SMatrix::<f64, 7, 7>::zeros();
    let mut n_feat = 0;
    // per kept feature: (Q1, R, W) to recover its position
    let mut blocks = Vec::new();
    for (fi, (_, obs)) in feats.iter().enumerate() {
        let rows = 2 * obs.len();
        let mut af = DMatrix::<f64>::zeros(rows, 3);
        let mut w = DMatrix::<f64>::zeros(rows, 7);
        for (j, &(k, c, bearing)) in obs.iter().enumerate() {
            let (t, r_k, a_k, _) = poses[k];
            let t_ic = &rig.t_i_c[c];
            let e = tangent_basis(&bearing);
            // weight: the inverse depth by the previous solution (angular error), else 1
            let s = prev
                .and_then(|p| {
                    let p_f = p.p_f[fi]?;
                    let p_k = p.v0 * t + p.g * (0.5 * t * t) + a_k;
                    let depth = t_ic.inverse().act(&r_k.inverse().act(&(p_f - p_k))).norm();
                    Some(1.0 / depth.clamp(0.1, 100.0))
                })
                .unwrap_or(1.0);
            let mm: SMatrix<f64, 2, 3> =
                e.transpose() * t_ic.r.inverse().matrix() * r_k.inverse().matrix() * s;
            let rhs: Vector2<f64> = mm * a_k + e.transpose() * t_ic.r.inverse().act(&t_ic.t) * s;
            for i in 0..2 {
                for q in 0..3 {
                    af[(2 * j + i, q)] = mm[(i, q)];
                    w[(2 * j + i, q)] = -t * mm[(i, q)];
                    w[(2 * j + i, 3 + q)] = -0.5 * t * t * mm[(i, q)];
                }
                w[(2 * j + i, 6)] = rhs[i];
            }
        }
        let ata: Matrix3<f64> = (af.transpose() * &af).fixed_view::<3, 3>(0, 0).into_owned();
        let ev = SymmetricEigen::new(ata).eigenvalues;
        let (lmin, lmax) = (ev.min(), ev.max());
        if !(lmax > 0.0) || (lmin.max(0.0) / lmax).sqrt() < cfg.min_feature_conditioning {
            continue;
        }
        let qr = af.clone().qr();
        let q1 = qr.q();
        let qtw = q1.transpose() * &w;
        let gram = w.transpose() * &w - qtw.transpose() * &qtw;
        g7 += gram.fixed_view::<7, 7>(0, 0);
        n_feat += 1;
        blocks.push((fi, qr.r(), qtw));
    }
    let nmat: SMatrix<f64, 6, 6> = g7.fixed_view::<6, 6>(0, 0).into_owned();
    let nvec: SMatrix<f64, 6, 1> = g7.fixed_view::<6, 1>(0, 6).into_owned();
    if n_feat < 3 {
        return Err(format!(
            "dynamic: {n_feat} features with parallax (min {})",
            cfg.min_features
        ));
    }
    let ev6 = SymmetricEigen::new(nmat).eigenvalues;
    let rec_cond = ev6.min().max(0.0) / ev6.max();
    let free = nmat.cholesky().map(|c| c.solve(&nvec));
    let g_free_norm = free
        .map(|x| x.fixed_rows::<3>(3).norm())
        .unwrap_or(f64::INFINITY);
    let nvv: Matrix3<f64> = nmat.fixed_view::<3, 3>(0, 0).into_owned();
    let nvg: Matrix3<f64> = nmat.fixed_view::<3, 3>(0, 3).into_owned();
    let ngg: Matrix3<f64> = nmat.fixed_view::<3, 3>(3, 3).into_owned();
    let nv = nvec.fixed_rows::<3>(0).into_owned();
    let ng = nvec.fixed_rows::<3>(3).into_owned();
    let Some(nvv_inv) = nvv.try_inverse() else {
        return Err("dynamic: velocity not observable (singular system)".into());
    };
    let dmat = ngg - nvg.transpose() * nvv_inv * nvg;
    let dvec = ng - nvg.transpose() * nvv_inv * nv;
    let g = constrained_gravity(&dmat, &dvec, rig.gravity)
        .ok_or("dynamic: gravity direction ambiguous (degenerate motion)")?;
    let v0 = nvv_inv * (nv - nvg * g);
    // feature positions: R p = Q1ᵀ(r − B x)
    let mut p_f = vec![None; feats.len()];
    let x6 = SMatrix::<f64, 6, 1>::from_iterator(v0.iter().chain(g.iter()).copied());
    for (fi, r, qtw) in blocks {
        let rhs = qtw.column(6) - qtw.columns(0, 6) * x6;
        let r3: Matrix3<f64> = r.fixed_view::<3, 3>(0, 0).into_owned();
        if let Some(ri) = r3.try_inverse() {
            p_f[fi] = Some(ri * Vector3::new(rhs[0], rhs[1], rhs[2]));
        }
    }
    Ok(LinearSolution {
        g,
        v0,
        g_free_norm,
        rec_cond,
        n_feat,
        p_f,
    })
}

type Pose = (f64, SO3<f64>, Vector3<f64>, Vector3<f64>);

/// Angular residual of one observation (`Eᵀ x_c/|x_c|`) and its Jacobian in `x_c`.
fn bearing_residual(b: &Vector3<f64>, x_c: &Vector3<f64>) -> (Vector2<f64>, SMatrix<f64, 2, 3>) {
    let e = tangent_basis(b);
    let n = x_c.norm().max(1e-9);
    let u = x_c / n;
    let j = e.transpose() * (Matrix3::identity() - u * u.transpose()) / n;
    (e.transpose() * u, j)
}

/// Gauss–Newton (Levenberg-damped, Schur complement on the features) on the angular bearing
/// errors over `[v0 (3); g tangent (2); p_f (3 each)]`, `|g|` kept; updates `sol` when the cost
/// decreases and returns the final RMS residual, rad.
fn refine(
    feats: &[(u64, Track)],
    poses: &[Pose],
    rig: &InitRig,
    sol: &mut LinearSolution,
    iters: usize,
) -> Option<f64> {
    let gn = rig.gravity;
    let cost =
        |v0: &Vector3<f64>, g: &Vector3<f64>, p_f: &[Option<Vector3<f64>>]| -> (f64, usize) {
            let mut c = 0.0;
            let mut m = 0;
            for (fi, (_, obs)) in feats.iter().enumerate() {
                let Some(p) = p_f[fi] else { continue };
                for &(k, ci, b) in obs {
                    let (t, r_k, a_k, _) = poses[k];
                    let p_k = v0 * t + g * (0.5 * t * t) + a_k;
                    let x_c = rig.t_i_c[ci].inverse().act(&r_k.inverse().act(&(p - p_k)));
                    c += bearing_residual(&b, &x_c).0.norm_squared();
                    m += 1;
                }
            }
            (c, m)
        };
    let (mut c0, m) = cost(&sol.v0, &sol.g, &sol.p_f);
    if m == 0 || !c0.is_finite() {
        return None;
    }
    let mut lambda = 1e-6;
    for _ in 0..iters {
        let gb = tangent_basis(&sol.g.normalize());
        let mut s5 = SMatrix::<f64, 5, 5>::zeros();
        let mut r5 = SMatrix::<f64, 5, 1>::zeros();
        let mut per_feat = Vec::new();
        for (fi, (_, obs)) in feats.iter().enumerate() {
            let Some(p) = sol.p_f[fi] else { continue };
            let mut hff = Matrix3::<f64>::zeros();
            let mut hfx = SMatrix::<f64, 3, 5>::zeros();
            let mut hxx = SMatrix::<f64, 5, 5>::zeros();
            let mut bf = Vector3::<f64>::zeros();
            let mut bx = SMatrix::<f64, 5, 1>::zeros();
            for &(k, ci, b) in obs {
                let (t, r_k, a_k, _) = poses[k];
                let p_k = sol.v0 * t + sol.g * (0.5 * t * t) + a_k;
                let t_ic = &rig.t_i_c[ci];
                let x_c = t_ic.inverse().act(&r_k.inverse().act(&(p - p_k)));
                let (r, ju) = bearing_residual(&b, &x_c);
                let c_mat = t_ic.r.inverse().matrix() * r_k.inverse().matrix();
                let jf: SMatrix<f64, 2, 3> = ju * c_mat;
                let mut jx = SMatrix::<f64, 2, 5>::zeros();
                jx.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-jf * t));
                jx.fixed_view_mut::<2, 2>(0, 3)
                    .copy_from(&(-jf * gb * (0.5 * t * t * gn)));
                hff += jf.transpose() * jf;
                hfx += jf.transpose() * jx;
                hxx += jx.transpose() * jx;
                bf += jf.transpose() * r;
                bx += jx.transpose() * r;
            }
            let hff_d = hff + Matrix3::identity() * (lambda * (1.0 + hff.trace()));
            let inv = hff_d.try_inverse()?;
            s5 += hxx - hfx.transpose() * inv * hfx;
            r5 += bx - hfx.transpose() * inv * bf;
            per_feat.push((fi, inv, hfx, bf));
        }
        let damp = lambda * (1.0 + s5.trace() / 5.0);
        let dx = (s5 + SMatrix::<f64, 5, 5>::identity() * damp)
            .cholesky()?
            .solve(&(-r5));
        let v0 = sol.v0 + dx.fixed_rows::<3>(0);
        let g = (sol.g / gn + gb * dx.fixed_rows::<2>(3)).normalize() * gn;
        let mut p_f = sol.p_f.clone();
        for (fi, inv, hfx, bf) in per_feat {
            let dp = -(inv * (bf + hfx * dx));
            p_f[fi] = p_f[fi].map(|p| p + dp);
        }
        let (c1, _) = cost(&v0, &g, &p_f);
        if c1.is_finite() && c1 < c0 {
            let done = c0 - c1 < 1e-10 * c0;
            (sol.v0, sol.g, sol.p_f, c0) = (v0, g, p_f, c1);
            lambda = (lambda * 0.1).max(1e-9);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
        }
    }
    Some((c0 / m as f64).sqrt())
}

/// `argmin gᵀDg − 2dᵀg` subject to `|g| = norm` (D symmetric): the secular equation
/// `Σ e_i²/(Λ_i − λ)² = norm²` on λ < Λ_min (monotone increasing there) by bisection.
/// `None` in the hard case (the component of `d` along the smallest eigenvector vanishes).
pub fn constrained_gravity(
    d_mat: &Matrix3<f64>,
    d: &Vector3<f64>,
    norm: f64,
) -> Option<Vector3<f64>> {
    let eig = SymmetricEigen::new(*d_mat);
    let (lam, q) = (eig.eigenvalues, eig.eigenvectors);
    let e = q.transpose() * d;
    let i0 = lam.imin();
    let l0 = lam[i0];
    let f = |mu: f64| -> f64 { (0..3).map(|i| (e[i] / (lam[i] - mu)).powi(2)).sum::<f64>() };
    let dn = d.norm();
    if !(dn > 0.0) || !dn.is_finite() || e[i0].abs() < 1e-12 * dn {
        return None;
    }
    // f(lo) ≤ norm² at lo = Λ_min − |d|/norm; f → ∞ at Λ_min
    let (mut lo, mut hi) = (l0 - dn / norm, l0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if f(mid) < norm * norm {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let mu = 0.5 * (lo + hi);
    let y = Vector3::from_fn(|i, _| e[i] / (lam[i] - mu));
    let g = q * y;
    g.iter()
        .all(|v| v.is_finite())
        .then(|| g * (norm / g.norm()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::spline::SplineSE3;
    use sim::features::{FeatureConfig, FeatureSim};
    use sim::imu_gen::ImuGenerator;

    /// Frames at 20 Hz and IMU at 200 Hz over `[t0, t0 + 1.2 s]` along `poses` (EuRoC rig,
    /// room scene), with or without noise (1 px, EuRoC IMU densities); `mono` drops cam1.
    fn window(
        poses: &[(i64, SE3<f64>)],
        t0: i64,
        noisy: bool,
        mono: bool,
    ) -> (Vec<ImuSample>, Vec<FeatureFrame>, InitRig, SplineSE3) {
        let mut rig = sim::rigs::euroc_rig(20.0, 200.0, sim::rigs::EUROC_NOISE);
        if mono {
            rig.cameras.truncate(1);
        }
        let spline = SplineSE3::fit(poses, 50_000_000).unwrap();
        let path: Vec<Vector3<f64>> = poses.iter().map(|p| p.1.t).collect();
        let scene = sim::scene::room_around(&path, 1.3, 7);
        let cfg = FeatureConfig {
            pixel_sigma: if noisy { 1.0 } else { 0.0 },
            ..FeatureConfig::default()
        };
        let mut fs = FeatureSim::new(&rig.cameras, &scene, cfg, 7);
        let n_imu = 2 * 200 + 1;
        let t_imu0 = t0 - 500_000_000;
        let imu_gen =
            ImuGenerator::new(&spline, sim::rigs::EUROC_NOISE, t_imu0, 5_000_000, n_imu, 3);
        let rows: Vec<_> = if noisy {
            imu_gen.collect()
        } else {
            imu_gen.noiseless().collect()
        };
        let imu: Vec<ImuSample> = rows.iter().map(|r| r.sample).collect();
        let frames = (0..=24)
            .map(|k| {
                let t = t0 + k * 50_000_000;
                fs.observe(t, &spline.pose(t))
            })
            .collect();
        let init_rig = InitRig {
            cams: rig.cameras.iter().map(|c| c.camera.clone()).collect(),
            t_i_c: rig.cameras.iter().map(|c| c.t_i_c).collect(),
            gravity: 9.81,
        };
        (imu, frames, init_rig, spline)
    }

    /// Feeds the frames (IMU up to each frame's time, as a back end holds it) and solves.
    fn run(
        imu: &[ImuSample],
        frames: &[FeatureFrame],
        rig: &InitRig,
        cfg: &DynamicInitConfig,
    ) -> Result<DynamicSolution, String> {
        let mut buf = DynamicBuffer::default();
        let mut last = Err("no frame".to_string());
        for f in frames {
            let k = imu.partition_point(|s| s.t_ns < f.t_ns) + 1;
            buf.push(&imu[..k.min(imu.len())], f.t_ns, f, rig, cfg);
            last = buf.solve(rig, cfg);
            if last.is_ok() {
                break;
            }
        }
        last
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.cross(b).norm().atan2(a.dot(b)).to_degrees()
    }

    #[test]
    fn secular_solution_is_the_constrained_minimum() {
        // the constrained minimum beats every other point of the sphere
        let a = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 0.3);
        let d = Vector3::new(-3.0, 20.0, 4.0);
        let g = constrained_gravity(&a, &d, 9.81).unwrap();
        assert!((g.norm() - 9.81).abs() < 1e-9);
        let cost = |x: &Vector3<f64>| x.dot(&(a * x)) - 2.0 * d.dot(x);
        for i in 0..2000 {
            let (u, v) = (i as f64 * 0.61803, i as f64 * 0.0031);
            let x = Vector3::new(u.cos() * v.sin(), u.sin() * v.sin(), v.cos()) * 9.81;
            assert!(cost(&g) <= cost(&x) + 1e-9, "{i}");
        }
    }

    #[test]
    fn recovers_gravity_and_velocity_of_a_moving_platform() {
        let rig0 = sim::rigs::euroc_rig(20.0, 200.0, sim::rigs::EUROC_NOISE);
        let poses = sim::paths::room_flight(0, 8.0, 5, &rig0.cameras[0].t_i_c);
        let cfg = DynamicInitConfig::default();
        // noise-free: exact to the integration error; noisy (1 px, EuRoC IMU): ≤ 1°, few cm/s
        for (noisy, mono, max_deg, max_vel) in [
            (false, false, 0.05, 0.005),
            (false, true, 0.05, 0.005),
            (true, false, 1.0, 0.05),
            (true, true, 1.0, 0.05),
        ] {
            for t0_s in [4, 6] {
                let t0 = t0_s * 1_000_000_000;
                let (imu, frames, rig, spline) = window(&poses, t0, noisy, mono);
                let s = run(&imu, &frames, &rig, &cfg).unwrap_or_else(|e| panic!("{e}"));
                let t_k = s.state.t_ns;
                let r_true = spline.pose(t_k).r;
                // roll and pitch: the gravity direction in the body at the last frame
                let z_est = s.state.t_w_i.r.inverse().act(&Vector3::z());
                let z_true = r_true.inverse().act(&Vector3::z());
                let deg = angle_deg(&z_est, &z_true);
                let v_est = s.state.t_w_i.r.inverse().act(&s.state.vel_w);
                let v_true = r_true.inverse().act(&spline.velocity_world(t_k));
                let dv = (v_est - v_true).norm();
                let g0_true = spline
                    .pose(t0)
                    .r
                    .inverse()
                    .act(&Vector3::new(0.0, 0.0, -9.81));
                let g_deg = angle_deg(&s.g_i0, &g0_true);
                eprintln!(
                    "noisy {noisy} mono {mono} t0 {t0_s}: {} frames {} feats, g0 {g_deg:.4}°, \
                     tilt at last {deg:.4}°, |dv| {dv:.4} m/s (|v| {:.2}), g err {:.3}, par {:.1}, \
                     rms {:?} rad",
                    s.frames,
                    s.features,
                    v_true.norm(),
                    s.gravity_error,
                    s.parallax_deg,
                    s.refined_rms_rad
                );
                assert!(g_deg < max_deg && deg < max_deg, "{g_deg} {deg}");
                assert!(dv < max_vel, "{dv}");
                assert!(v_true.norm() > 0.3, "the platform moves");
            }
        }
    }

    #[test]
    fn initializer_goes_dynamic_when_moving() {
        use crate::{InitMode, Initializer, StaticInitConfig};
        let rig0 = sim::rigs::euroc_rig(20.0, 200.0, sim::rigs::EUROC_NOISE);
        let poses = sim::paths::room_flight(0, 8.0, 5, &rig0.cameras[0].t_i_c);
        let (imu, frames, rig, _) = window(&poses, 4_000_000_000, true, false);
        let mut init = Initializer::new(InitMode::Data, None, StaticInitConfig::default());
        init.set_rig(rig);
        let mut got = None;
        for (k, f) in frames.iter().enumerate() {
            let n = imu.partition_point(|s| s.t_ns < f.t_ns) + 1;
            if let Some(i) = init.try_init_frame::<f32>(&imu[..n], f.t_ns, f, false) {
                got = Some((k, i));
                break;
            }
            let why = init.last_refusal().unwrap_or("");
            assert!(
                why.contains("IMU samples") || why.contains("dynamic:"),
                "{why}"
            );
        }
        let (k, i) = got.expect("initialized");
        assert!((18..=20).contains(&k), "frame {k}");
        assert!(i.how.starts_with("dynamic initialization at"), "{}", i.how);
        assert!(i.how.contains("0.90 s after the first frame"), "{}", i.how);
        // without the frames (try_init) it stays static-only
        let mut init = Initializer::new(InitMode::Data, None, StaticInitConfig::default());
        assert!(init.try_init::<f64>(&imu, 5_000_000_000, false).is_none());
        assert!(init.last_refusal().unwrap().starts_with("moving"));
    }

    #[test]
    fn refuses_static_and_pure_rotation_windows() {
        let cfg = DynamicInitConfig::default();
        let t_w_i = SE3::new(
            SO3::exp(&Vector3::new(0.1, -0.05, 0.3)),
            Vector3::new(0.0, 0.0, 1.5),
        );
        let grid = |f: &dyn Fn(f64) -> SE3<f64>| -> Vec<(i64, SE3<f64>)> {
            (0..=80)
                .map(|k| (k * 50_000_000, f(k as f64 * 0.05)))
                .collect()
        };
        let still = grid(&|_| t_w_i);
        // rotation about cam0's centre (0.5 rad/s yaw, nodding pitch): no parallax in cam0
        let t_i_c = sim::rigs::euroc_rig(20.0, 200.0, sim::rigs::EUROC_NOISE).cameras[0].t_i_c;
        let t_w_c = t_w_i * t_i_c;
        let spin = grid(&|t| {
            let r = SO3::exp(&Vector3::new(0.0, 0.0, 0.5 * t))
                * SO3::exp(&Vector3::new(0.0, 0.2 * (2.0 * t).sin(), 0.0));
            SE3::new(r * t_w_c.r, t_w_c.t) * t_i_c.inverse()
        });
        type Case<'a> = (&'a str, &'a [(i64, SE3<f64>)], &'a [(bool, bool)]);
        let cases: [Case; 2] = [
            (
                "static",
                &still,
                &[(false, true), (true, true), (true, false)],
            ),
            ("pure rotation", &spin[..], &[(false, true), (true, true)]),
        ];
        for (name, poses, combos) in cases {
            for &(noisy, mono) in combos {
                let (imu, frames, rig, _) = window(poses, 1_000_000_000, noisy, mono);
                let e = run(&imu, &frames, &rig, &cfg).unwrap_err();
                eprintln!("{name} noisy {noisy} mono {mono}: {e}");
                assert!(e.contains("parallax"), "{name}: {e}");
            }
        }
    }
}
