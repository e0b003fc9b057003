//! SR-VINS: the square-root sliding-window filter of seed 000 (and an EKF baseline in the same
//! code), as a [`backend::Backend`].
//!
//! **State** (seed 000 eq. 12), error-state columns in this order:
//!
//! | block | dim | tangent |
//! |---|---|---|
//! | IMU | 15 | [`imu::NavState::boxplus`]: `[δp, δφ, δv, δbg, δba]`, `R ← exp(δφ)R` (world) |
//! | time offset `t_d` (if calibrated) | 1 | `t_imu = t_cam + t_d`, s |
//! | per camera: extrinsics `T_i_c` (if calibrated) | 6 | `[δp, δφ]`, `R_i_c ← exp(δφ)R_i_c` |
//! | per camera: intrinsics (if calibrated) | n_params | additive |
//! | clones, newest first | 6 each | `[δp, δφ]` of `T_w_i` at the frame's IMU time |
//! | SLAM features, newest last | 3 each | global 3-D point, additive |
//!
//! The uncertainty is `P = UᵀU` with `U` upper triangular (`--update pqr|llt`) or `P` itself
//! (`--update ekf`, Joseph form). Per frame (Algorithm 1 of seed 000, update before the
//! marginalization as OpenVINS): propagate with the `imu` crate's preintegration and clone
//! (one staircase QR), MSCKF features (triangulated global points, nullspace projection,
//! χ² gate with 2N−3 dof), SLAM re-observations (χ², 2N dof), SLAM delayed initialization
//! into `U` (eqs. 24–27), one batched update (eq. 29), then the marginalization of lost SLAM
//! features and of the oldest clone (eq. 19).

mod chi2;
mod compress;
mod config;
mod cov;
#[cfg(test)]
mod tests;

pub use chi2::chi2_95;
pub use config::{FilterConfig, UpdateKind};

use backend::{Backend, BackendError, Diagnostics, Estimate, InitRig, Initializer, StageClock};
use camera::Camera;
use cov::Cov;
use faer::{Col, Mat};
use geometry::{SE3, SO3, Scalar};
use imu::{ImuNoise, NavState, Preintegration};
use measurement::{FeatureFrame, ImuSample};
use nalgebra::{Matrix3, SVector, Vector2, Vector3};
use sqrt::SqrtScalar;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};

/// Errors building a filter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterSetupError {
    /// The rig cannot be used (no camera, no IMU).
    #[error("filter: {0}")]
    Rig(String),
    /// The configuration is inconsistent.
    #[error("filter: config: {0}")]
    Config(String),
}

/// One camera with its (estimated) calibration and its state columns.
#[derive(Clone, Debug)]
struct CamState<S: Scalar> {
    cam: Camera<S>,
    t_i_c: SE3<S>,
    extr_col: Option<usize>,
    intr_col: Option<usize>,
    /// Series names of its calibration estimate: `t_i_c.{x,y,z}_m`, `r_i_c.{x,y,z}_rad`,
    /// `intr{k}` (made once: the per-frame path does not format strings).
    keys: Vec<String>,
    /// Series names of the extrinsics' standard deviations: `t_i_c.sigma_m` and
    /// `r_i_c.sigma_rad` (root of the trace of the 3×3 marginal covariance).
    sigma_keys: [String; 2],
}

/// A stochastic clone: the IMU pose at a frame's IMU time.
#[derive(Clone, Copy, Debug)]
struct CloneState<S: Scalar> {
    t_ns: i64,
    pose: SE3<S>,
    /// First-estimate position (the prediction at cloning), for the FEJ Jacobians.
    p_fej: Vector3<S>,
}

/// One observation of a track: clone time, camera, pixel.
#[derive(Clone, Copy, Debug)]
struct Obs {
    t_ns: i64,
    cam: usize,
    uv: Vector2<f64>,
}

/// The most observations of one camera in `obs` (one per clone time and camera): the number
/// of clones the track spans as OpenVINS counts it.
fn clones_seen(obs: &[Obs], n_cams: usize) -> usize {
    if n_cams == 1 {
        return obs.len();
    }
    (0..n_cams)
        .map(|c| obs.iter().filter(|o| o.cam == c).count())
        .max()
        .unwrap_or(0)
}

/// A SLAM feature in the state (global 3-D point).
#[derive(Clone, Copy, Debug)]
struct SlamFeature<S: Scalar> {
    id: u64,
    p_w: Vector3<S>,
    /// First estimate (the linearization point of its initialization).
    p_fej: Vector3<S>,
    fails: u32,
}

/// IMU samples buffered before the oldest no longer needed are dropped (20 s at 200 Hz).
const IMU_BUF_MAX: usize = 4096;

/// Per-frame buffers, kept between frames so that the square-root filter's frame allocates
/// nothing once the window is full (capacities only grow): the feature bookkeeping, one
/// feature's rows, the stacked update rows and `δx`.
struct Work<S: SqrtScalar> {
    slam_ids: HashMap<u64, usize>,
    seen: HashSet<u64>,
    slam_obs: Vec<(usize, Obs)>,
    /// One SLAM feature's observations of this frame.
    slam_group: Vec<Obs>,
    lost: Vec<(usize, u64)>,
    marg: Vec<(usize, u64)>,
    maxtrack: Vec<(usize, u64)>,
    msckf: Vec<(usize, u64)>,
    slam_new: Vec<u64>,
    slam_seen: Vec<bool>,
    drop: Vec<usize>,
    empty: Vec<u64>,
    /// Observation vectors of finished tracks, reused by new ones.
    pool: Vec<Vec<Obs>>,
    /// The most observations a track holds (one per clone and camera): new vectors' capacity.
    track_cap: usize,
    /// One feature's whitened `[H_x | H_f | r]`, and a copy for SLAM initialization's χ².
    hx: Mat<S>,
    hf: Mat<S>,
    r: Col<S>,
    hx2: Mat<S>,
    hf2: Mat<S>,
    r2: Col<S>,
    cols: Vec<usize>,
    v: Vec<S>,
    /// The stacked rows of the batched update (`m` used; the width is the largest state).
    h: Mat<S>,
    hr: Col<S>,
    m: usize,
    /// `[H | r]` of the MSCKF rows' compression and its QR workspace (`compress`).
    cq: Mat<S>,
    cq_buf: cov::GrowBuf,
    dx: Col<S>,
    phi: Mat<S>,
    w: Mat<S>,
    q: Mat<S>,
}

impl<S: SqrtScalar> Default for Work<S> {
    fn default() -> Self {
        Self {
            slam_ids: HashMap::new(),
            seen: HashSet::new(),
            slam_obs: Vec::new(),
            slam_group: Vec::new(),
            lost: Vec::new(),
            marg: Vec::new(),
            maxtrack: Vec::new(),
            msckf: Vec::new(),
            slam_new: Vec::new(),
            slam_seen: Vec::new(),
            drop: Vec::new(),
            empty: Vec::new(),
            pool: Vec::new(),
            track_cap: 0,
            hx: Mat::new(),
            hf: Mat::new(),
            r: Col::zeros(0),
            hx2: Mat::new(),
            hf2: Mat::new(),
            r2: Col::zeros(0),
            cols: Vec::new(),
            v: Vec::new(),
            h: Mat::new(),
            hr: Col::zeros(0),
            m: 0,
            cq: Mat::new(),
            cq_buf: cov::GrowBuf::default(),
            dx: Col::zeros(0),
            // empty: `Default` is what `mem::take` leaves behind each frame (no allocation);
            // the filter sizes these once
            phi: Mat::new(),
            w: Mat::new(),
            q: Mat::new(),
        }
    }
}

impl<S: SqrtScalar> Work<S> {
    /// Appends whitened rows `(h, r)` (over the first `h.ncols()` states) to the update rows
    /// `(hs, rs)` of which `m` are used (fields of a `Work`, passed apart so that the source
    /// may be another of its buffers).
    fn push_rows(
        hs: &mut Mat<S>,
        rs: &mut Col<S>,
        m: &mut usize,
        h: faer::MatRef<'_, S>,
        r: faer::ColRef<'_, S>,
    ) {
        let (mb, nb) = h.shape();
        let width = hs.ncols().max(nb);
        let m0 = *m;
        hs.resize_with(m0 + mb, width, |_, _| S::zero());
        rs.resize_with(m0 + mb, |_| S::zero());
        hs.as_mut().submatrix_mut(m0, 0, mb, nb).copy_from(h);
        rs.as_mut().subrows_mut(m0, mb).copy_from(r);
        *m = m0 + mb;
    }

    /// Starts the rows of a new update, `width` states wide.
    fn clear_rows(&mut self, width: usize) {
        self.m = 0;
        self.h.truncate(0, self.h.ncols());
        self.h
            .resize_with(0, width.max(self.h.ncols()), |_, _| S::zero());
        self.hr.truncate(0);
    }

    /// An empty observation vector for a new track, from the pool when it has one.
    fn track_vec(&mut self) -> Vec<Obs> {
        let cap = self.track_cap;
        self.pool.pop().unwrap_or_else(|| Vec::with_capacity(cap))
    }

    /// Returns a finished track's observation vector to the pool (capacity kept).
    fn recycle(pool: &mut Vec<Vec<Obs>>, mut v: Vec<Obs>) {
        v.clear();
        pool.push(v);
    }
}

/// Copies a 15 × 15 nalgebra matrix into `dst`.
fn copy15<S: Scalar + faer::traits::ComplexField>(
    dst: &mut Mat<S>,
    m: &nalgebra::SMatrix<S, 15, 15>,
) {
    for j in 0..15 {
        for i in 0..15 {
            dst[(i, j)] = m[(i, j)];
        }
    }
}

/// The SR-VINS filter back end over precision `S`.
pub struct Filter<S: SqrtScalar> {
    cfg: FilterConfig,
    noise: ImuNoise,
    gravity: Vector3<S>,
    init: Initializer,
    diag: Diagnostics,
    imu_buf: Vec<ImuSample>,
    // state
    initialized: bool,
    t_init_ns: i64,
    x: NavState<S>,
    /// First estimates (predictions) of the IMU position and velocity (FEJ).
    x_fej: (Vector3<S>, Vector3<S>),
    td: S,
    td_col: Option<usize>,
    cams: Vec<CamState<S>>,
    clone_start: usize,
    clones: VecDeque<CloneState<S>>,
    slam: Vec<SlamFeature<S>>,
    cov: Cov<S>,
    tracks: HashMap<u64, Vec<Obs>>,
    frames: u64,
    work: Work<S>,
    /// Largest state dimension (full window, all SLAM features).
    n_max: usize,
    /// Prior standard deviations of the error state without clones ([`Backend::reset`]).
    sigma0: Vec<f64>,
}

/// Column `c` of an owned (column-major) matrix as a slice.
fn col_slice<S: SqrtScalar>(a: &mut Mat<S>, c: usize) -> &mut [S] {
    a.col_mut(c).try_as_col_major_mut().unwrap().as_slice_mut()
}

impl<S: SqrtScalar> Filter<S> {
    /// A filter for `rig` (cameras and IMU noise); `init` gives the first state
    /// ([`backend::Initializer`]; `Some(gt)` starts from the ground truth at the first frame it
    /// covers, `None` from the IMU at rest).
    pub fn new(
        cfg: FilterConfig,
        rig: &calib::Rig,
        init: impl Into<Initializer>,
    ) -> Result<Self, FilterSetupError> {
        let init = init.into();
        if rig.cameras.is_empty() {
            return Err(FilterSetupError::Rig("the rig has no camera".into()));
        }
        let imu = rig
            .imu
            .ok_or_else(|| FilterSetupError::Rig("the rig has no IMU noise model".into()))?;
        if cfg.max_clones < 2 {
            return Err(FilterSetupError::Config(
                "max_clones must be at least 2".into(),
            ));
        }
        if cfg.sigma_px.is_nan() || cfg.sigma_px <= 0.0 {
            return Err(FilterSetupError::Config("sigma_px must be positive".into()));
        }
        // layout: IMU | t_d | per camera extrinsics, intrinsics | clones | SLAM
        let mut sig: Vec<f64> = Vec::new();
        let s = [
            cfg.init_sigma_pos_m,
            cfg.init_sigma_ori_rad,
            cfg.init_sigma_vel_mps,
            cfg.init_sigma_bg,
            cfg.init_sigma_ba,
        ];
        for v in s {
            sig.extend([v; 3]);
        }
        let td_col = cfg.calib_time_offset.then(|| {
            sig.push(cfg.prior_time_offset_s);
            15
        });
        let mut cams = Vec::new();
        for c in &rig.cameras {
            let extr_col = cfg.calib_extrinsics.then(|| {
                let at = sig.len();
                sig.extend([cfg.prior_extr_trans_m; 3]);
                sig.extend([cfg.prior_extr_rot_rad; 3]);
                at
            });
            let np = c.camera.n_params();
            let intr_col = cfg.calib_intrinsics.then(|| {
                let at = sig.len();
                for k in 0..np {
                    sig.push(if k < 4 {
                        cfg.prior_focal_center_px
                    } else {
                        cfg.prior_distortion
                    });
                }
                at
            });
            let i = cams.len();
            let mut keys: Vec<String> = Vec::new();
            for name in ["x", "y", "z"] {
                keys.push(format!("calib.cam{i}.t_i_c.{name}_m"));
            }
            for name in ["x", "y", "z"] {
                keys.push(format!("calib.cam{i}.r_i_c.{name}_rad"));
            }
            keys.extend((0..np).map(|k| format!("calib.cam{i}.intr{k}")));
            cams.push(CamState {
                cam: c.camera.cast(),
                t_i_c: c.t_i_c.cast(),
                extr_col,
                intr_col,
                keys,
                sigma_keys: [
                    format!("calib.cam{i}.t_i_c.sigma_m"),
                    format!("calib.cam{i}.r_i_c.sigma_rad"),
                ],
            });
        }
        let clone_start = sig.len();
        let mut cov = Cov::from_sigmas(&sig, cfg.update);
        // the full window plus one clone, every SLAM feature; rows: every MSCKF and SLAM
        // initialization track over all clones and cameras, and the SLAM re-observations
        let n_max = clone_start + 6 * (cfg.max_clones + 1) + 3 * cfg.max_slam;
        let nc = rig.cameras.len();
        let track_rows = 2 * nc * (cfg.max_clones + 1);
        let m_max =
            (cfg.max_msckf_in_update + cfg.max_slam_in_update) * track_rows + 2 * nc * cfg.max_slam;
        cov.reserve(n_max, m_max);
        let mut work = Work {
            phi: Mat::zeros(15, 15),
            w: Mat::zeros(15, 15),
            q: Mat::zeros(15, 15),
            ..Work::default()
        };
        // the track bookkeeping, for `reserve_tracks` alive at once: capacities that would
        // otherwise reach their high-water mark at some frame long after the start
        let nt = cfg.reserve_tracks;
        let track_cap = nc * (cfg.max_clones + 1);
        work.track_cap = track_cap;
        work.pool = (0..nt).map(|_| Vec::with_capacity(track_cap)).collect();
        work.pool.reserve(nt);
        work.seen.reserve(nt);
        work.slam_ids.reserve(cfg.max_slam);
        work.slam_obs.reserve(nc * cfg.max_slam);
        work.slam_group.reserve(track_cap);
        for v in [
            &mut work.lost,
            &mut work.marg,
            &mut work.maxtrack,
            &mut work.msckf,
        ] {
            v.reserve(nt);
        }
        work.slam_new.reserve(cfg.max_slam);
        work.slam_seen.reserve(cfg.max_slam);
        work.drop.reserve(n_max);
        work.empty.reserve(nt);
        work.h.reserve(m_max, n_max);
        work.hr.reserve(m_max);
        work.hx.reserve(track_rows, n_max);
        work.hx2.reserve(track_rows, n_max);
        // the MSCKF rows' compression: at most every MSCKF row, over the states before SLAM
        let (msckf_rows, msckf_cols) = (
            cfg.max_msckf_in_update * track_rows,
            clone_start + 6 * (cfg.max_clones + 1) + 1,
        );
        work.cq.reserve(msckf_rows, msckf_cols);
        let _ = work.cq_buf.stack(sqrt::filter::staircase_qr_scratch::<S>(
            msckf_rows,
            msckf_cols,
            faer::Par::Seq,
        ));
        let (max_clones, max_slam) = (cfg.max_clones, cfg.max_slam);
        // dynamic initialization unprojects with the same cameras (in f64)
        let mut init = init;
        init.set_rig(InitRig {
            cams: rig.cameras.iter().map(|c| c.camera.clone()).collect(),
            t_i_c: rig.cameras.iter().map(|c| c.t_i_c).collect(),
            gravity: cfg.gravity,
        });
        Ok(Self {
            sigma0: sig,
            noise: imu.noise,
            gravity: Vector3::new(S::zero(), S::zero(), S::c(-cfg.gravity)),
            cfg,
            init,
            diag: Diagnostics::default(),
            imu_buf: Vec::with_capacity(IMU_BUF_MAX + 1),
            initialized: false,
            t_init_ns: 0,
            x: NavState::identity(0),
            x_fej: (Vector3::zeros(), Vector3::zeros()),
            td: S::c(rig.time_offset_ns as f64 * 1e-9),
            td_col,
            cams,
            clone_start,
            clones: VecDeque::with_capacity(max_clones + 2),
            slam: Vec::with_capacity(max_slam),
            cov,
            tracks: HashMap::with_capacity(nt),
            frames: 0,
            work,
            n_max,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// Current estimate of the camera–IMU time offset, s.
    pub fn time_offset_s(&self) -> f64 {
        self.td.f64()
    }

    /// Current extrinsics `T_i_c` of camera `i`.
    pub fn extrinsics(&self, i: usize) -> SE3<f64> {
        self.cams[i].t_i_c.cast()
    }

    /// Current intrinsics of camera `i`.
    pub fn intrinsics(&self, i: usize) -> Vec<f64> {
        self.cams[i].cam.params().iter().map(|v| v.f64()).collect()
    }

    /// Dimension of the error state.
    pub fn state_dim(&self) -> usize {
        self.cov.dim()
    }

    /// Number of SLAM features in the state.
    pub fn slam_count(&self) -> usize {
        self.slam.len()
    }

    /// Full covariance `P` of the error state (f64), for tests and diagnostics.
    pub fn covariance(&self) -> Vec<Vec<f64>> {
        self.cov.covariance()
    }

    fn slam_start(&self) -> usize {
        self.clone_start + 6 * self.clones.len()
    }

    fn td_ns(&self) -> i64 {
        (self.td.f64() * 1e9).round() as i64
    }

    /// The gyro reading at `t_ns` (nearest sample at or before).
    fn gyro_at(&self, t_ns: i64) -> Vector3<S> {
        let k = self.imu_buf.partition_point(|s| s.t_ns <= t_ns);
        let s = &self.imu_buf[k.saturating_sub(1).min(self.imu_buf.len() - 1)];
        s.gyro.map(S::c)
    }

    /// Propagates the IMU state to `t_ns` and clones it (seed 000 eq. 18).
    fn propagate_and_clone(&mut self, t_ns: i64) -> Result<(), BackendError> {
        let ni = 15;
        if t_ns > self.x.t_ns {
            let pre = Preintegration::integrate(
                &self.imu_buf,
                self.x.t_ns,
                t_ns,
                self.x.bias_gyro,
                self.x.bias_accel,
                &self.noise,
            )
            .map_err(|e| BackendError::BadInput(format!("propagation: {e}")))?;
            let mut tr = imu::transition(&pre, &self.x, &self.gravity, &self.noise);
            let w = tr
                .noise_sqrt_upper(self.x.t_ns, t_ns)
                .map_err(|e| BackendError::BadInput(format!("propagation: {e}")))?;
            let xj = pre.predict(&self.x, &self.gravity);
            if self.cfg.fej {
                // first-estimate Jacobians (Li & Mourikis): Φ_pφ, Φ_vφ from the previous
                // prediction of p_i, v_i, so that the unobservable yaw stays unobservable
                let dt = pre.dt();
                let (p_i, v_i) = self.x_fej;
                let g = self.gravity;
                let dp = xj.t_w_i.t - p_i - v_i * dt - g * (S::c(0.5) * dt * dt);
                let dv = xj.vel_w - v_i - g * dt;
                tr.phi
                    .fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&(-SO3::hat(&dp)));
                tr.phi
                    .fixed_view_mut::<3, 3>(6, 3)
                    .copy_from(&(-SO3::hat(&dv)));
            }
            self.x = xj;
            copy15(&mut self.work.phi, &tr.phi);
            copy15(&mut self.work.w, &w);
            copy15(&mut self.work.q, &tr.q);
        } else {
            let id = nalgebra::SMatrix::<S, 15, 15>::identity();
            copy15(&mut self.work.phi, &id);
            self.work.w.fill(S::zero());
            self.work.q.fill(S::zero());
        }
        let (phi, w_half, q) = (&self.work.phi, &self.work.w, &self.work.q);
        debug_assert_eq!(phi.nrows(), ni);
        let td = self.td_col.map(|c| {
            // d pose(t_cam + t_d)/d t_d = [v_w; R(ω − bg)]
            let w = self.x.t_w_i.r.act(&(self.gyro_at(t_ns) - self.x.bias_gyro));
            let v = self.x.vel_w;
            (c, [v.x, v.y, v.z, w.x, w.y, w.z])
        });
        self.cov
            .propagate_clone(
                phi.as_ref(),
                w_half.as_ref(),
                q.as_ref(),
                self.clone_start,
                td,
            )
            .map_err(|e| BackendError::Fatal(format!("propagation: {e}")))?;
        self.x_fej = (self.x.t_w_i.t, self.x.vel_w);
        self.clones.push_front(CloneState {
            t_ns,
            pose: self.x.t_w_i,
            p_fej: self.x.t_w_i.t,
        });
        Ok(())
    }

    /// Index of the clone at `t_ns`.
    fn clone_index(&self, t_ns: i64) -> Option<usize> {
        self.clones.iter().position(|c| c.t_ns == t_ns)
    }

    /// Triangulates a global point from `obs` (f64): linear ray intersection, then
    /// Gauss–Newton on the reprojection error.
    fn triangulate(&self, obs: &[Obs]) -> Option<Vector3<f64>> {
        // the camera pose and unit ray of one observation
        let ray = |o: &Obs| -> Option<(SE3<f64>, Vector3<f64>)> {
            let k = self.clone_index(o.t_ns)?;
            let c = &self.cams[o.cam];
            let t_w_c: SE3<f64> = (self.clones[k].pose * c.t_i_c).cast();
            let b = c.cam.cast::<f64>().unproject(&o.uv)?;
            Some((t_w_c, t_w_c.r.act(&b).normalize()))
        };
        let mut a = Matrix3::<f64>::zeros();
        let mut rhs = Vector3::<f64>::zeros();
        for o in obs {
            let (t, d) = ray(o)?;
            let m = Matrix3::identity() - d * d.transpose();
            a += m;
            rhs += m * t.t;
        }
        let eig = nalgebra::SymmetricEigen::new(a).eigenvalues;
        let (lo, hi) = (eig.min(), eig.max());
        if lo.is_nan() || lo <= 0.0 || hi / lo > self.cfg.max_triangulation_cond {
            return None;
        }
        let mut p = a.lu().solve(&rhs)?;
        // Gauss–Newton refinement
        for _ in 0..5 {
            let mut jtj = Matrix3::<f64>::zeros();
            let mut jtr = Vector3::<f64>::zeros();
            for o in obs {
                let k = self.clone_index(o.t_ns)?;
                let c = &self.cams[o.cam];
                let rep = factors::reproject_global(
                    &p,
                    &self.clones[k].pose.cast(),
                    &c.t_i_c.cast(),
                    &c.cam.cast::<f64>(),
                    &o.uv,
                )?;
                jtj += rep.d_point.transpose() * rep.d_point;
                jtr += rep.d_point.transpose() * rep.r;
            }
            let step = jtj.cholesky()?.solve(&(-jtr));
            p += step;
            if step.norm() < 1e-6 * (1.0 + p.norm()) {
                break;
            }
        }
        // depth checks
        for o in obs {
            let (t, _) = ray(o)?;
            let pc = t.inverse().act(&p);
            if !(pc.z > self.cfg.min_depth_m && pc.z < self.cfg.max_depth_m) {
                return None;
            }
        }
        p.iter().all(|v| v.is_finite()).then_some(p)
    }

    /// Whitened stacked rows `[H_x | H_f | r]` of the observations `obs` of a point `p_w`
    /// (feature columns separately, 3 wide) into `hx` (2N × n), `hf`, `r` (resized, no
    /// allocation once large enough). `r` is the innovation `z − π`. `None`: a clone is
    /// missing or a projection is invalid.
    #[allow(clippy::too_many_arguments)]
    fn feature_rows(
        &self,
        obs: &[Obs],
        p_w: &Vector3<S>,
        p_fej: &Vector3<S>,
        n: usize,
        hx: &mut Mat<S>,
        hf: &mut Mat<S>,
        r: &mut Col<S>,
    ) -> Option<()> {
        let m = 2 * obs.len();
        let w = S::c(1.0 / self.cfg.sigma_px);
        hx.resize_with(m, n, |_, _| S::zero());
        hx.fill(S::zero());
        hf.resize_with(m, 3, |_, _| S::zero());
        hf.fill(S::zero());
        r.resize_with(m, |_| S::zero());
        r.fill(S::zero());
        for (o_i, o) in obs.iter().enumerate() {
            let k = self.clone_index(o.t_ns)?;
            let c = &self.cams[o.cam];
            let z = o.uv.map(S::c);
            let mut rep =
                factors::reproject_global(p_w, &self.clones[k].pose, &c.t_i_c, &c.cam, &z)?;
            if self.cfg.fej {
                // ∂r/∂δφ = ∂r/∂p_w·[p_w − p_w_i]ₓ at the first estimates of point and clone
                let d = p_fej - self.clones[k].p_fej;
                let dphi = rep.d_point * SO3::hat(&d);
                rep.d_pose.fixed_view_mut::<2, 3>(0, 3).copy_from(&dphi);
            }
            let col = self.clone_start + 6 * k;
            for a in 0..2 {
                let row = 2 * o_i + a;
                r[row] = -rep.r[a] * w;
                for b in 0..6 {
                    hx[(row, col + b)] = rep.d_pose[(a, b)] * w;
                }
                for b in 0..3 {
                    hf[(row, b)] = rep.d_point[(a, b)] * w;
                }
                if let Some(e) = c.extr_col {
                    for b in 0..6 {
                        hx[(row, e + b)] += rep.d_extr[(a, b)] * w;
                    }
                }
                if let Some(ic) = c.intr_col {
                    for b in 0..c.cam.n_params() {
                        hx[(row, ic + b)] += rep.d_intr[(a, b)] * w;
                    }
                }
            }
        }
        Some(())
    }

    /// Left-nullspace projection of `H_f` (m × 3) applied to `[H_x | r]` in place by three
    /// Householder reflections (seed 000 eq. 22): the projected rows are rows `3..m` of `hx`
    /// and `r`. Only the nonzero columns of `H_x` (the observing clones and the calibration)
    /// are reflected: zero columns stay zero. `cols` and `v` are scratch.
    fn nullspace_project(
        hx: &mut Mat<S>,
        hf: &mut Mat<S>,
        r: &mut Col<S>,
        cols: &mut Vec<usize>,
        v: &mut Vec<S>,
    ) {
        let (m, n) = hx.shape();
        let z = S::zero();
        cols.clear();
        cols.extend((0..n).filter(|&c| hx.col(c).iter().any(|&x| x != z)));
        // `s ← β vᵀ x[j..]`, `x[j..] −= s v` on a contiguous column `x` (skipped when `s = 0`)
        let reflect = |x: &mut [S], v: &[S], j: usize, beta: S, skip_zero: bool| {
            let x = &mut x[j..];
            let mut s = S::zero();
            for (&vt, &xt) in v.iter().zip(x.iter()) {
                s += vt * xt;
            }
            let s = s * beta;
            if !(skip_zero && s == S::zero()) {
                for (xt, &vt) in x.iter_mut().zip(v) {
                    *xt -= s * vt;
                }
            }
        };
        for j in 0..3 {
            // reflector zeroing hf[j+1.., j]
            let mut norm = S::zero();
            for i in j..m {
                norm += hf[(i, j)] * hf[(i, j)];
            }
            let norm = S::c(norm.f64().sqrt());
            if norm == S::zero() {
                continue;
            }
            let alpha = if hf[(j, j)] > S::zero() { -norm } else { norm };
            v.clear();
            v.extend((j..m).map(|i| hf[(i, j)]));
            v[0] -= alpha;
            let vv: S = v.iter().fold(S::zero(), |a, &x| a + x * x);
            if vv == S::zero() {
                continue;
            }
            let beta = S::c(2.0) / vv;
            for c in j..3 {
                reflect(col_slice(hf, c), v, j, beta, false);
            }
            for &c in cols.iter() {
                reflect(col_slice(hx, c), v, j, beta, true);
            }
            reflect(
                r.as_mut().try_as_col_major_mut().unwrap().as_slice_mut(),
                v,
                j,
                beta,
                false,
            );
        }
    }

    /// χ² gate of whitened rows (dof = rows, unless given).
    fn chi2_ok(&mut self, h: faer::MatRef<'_, S>, r: faer::ColRef<'_, S>, dof: usize) -> bool {
        match self.cov.mahalanobis(h, r) {
            Ok(d) => d <= self.cfg.chi2_multiplier * chi2_95(dof),
            Err(_) => false,
        }
    }

    /// Applies `δx` to the whole state.
    fn apply(&mut self, dx: &Col<S>) {
        let mut d15 = SVector::<S, 15>::zeros();
        for i in 0..15 {
            d15[i] = dx[i];
        }
        self.x = self.x.boxplus(&d15);
        if let Some(c) = self.td_col {
            self.td += dx[c];
        }
        for cam in &mut self.cams {
            if let Some(e) = cam.extr_col {
                let dp = Vector3::new(dx[e], dx[e + 1], dx[e + 2]);
                let dphi = Vector3::new(dx[e + 3], dx[e + 4], dx[e + 5]);
                cam.t_i_c = SE3::new(SO3::exp(&dphi) * cam.t_i_c.r, cam.t_i_c.t + dp);
            }
            if let Some(ic) = cam.intr_col {
                let np = cam.cam.n_params();
                let mut p = cam.cam.params_array();
                for (k, v) in p.iter_mut().enumerate().take(np) {
                    *v += dx[ic + k];
                }
                cam.cam.set_params(&p[..np]);
            }
        }
        for (k, c) in self.clones.iter_mut().enumerate() {
            let o = self.clone_start + 6 * k;
            let dp = Vector3::new(dx[o], dx[o + 1], dx[o + 2]);
            let dphi = Vector3::new(dx[o + 3], dx[o + 4], dx[o + 5]);
            c.pose = SE3::new(SO3::exp(&dphi) * c.pose.r, c.pose.t + dp);
        }
        let s0 = self.slam_start();
        for (j, f) in self.slam.iter_mut().enumerate() {
            for a in 0..3 {
                f.p_w[a] += dx[s0 + 3 * j + a];
            }
        }
    }

    fn estimate(&self, t_ns: i64) -> Estimate<S> {
        Estimate {
            t_ns,
            state: NavState { t_ns, ..self.x },
            pose_cov: Some(Box::new(self.cov.marginal6(0))),
        }
    }

    fn record_calibration(&mut self, t_ns: i64) {
        if let Some(col) = self.td_col {
            let v = self.td.f64() * 1e3;
            self.diag.push_series("calib.time_offset_ms", t_ns, v);
            let sd = self.cov.variance(col).sqrt() * 1e3;
            self.diag
                .push_series("calib.time_offset_sigma_ms", t_ns, sd);
        }
        for c in &self.cams {
            let (t, r) = (c.t_i_c.t.map(|v| v.f64()), c.t_i_c.r.cast::<f64>().log());
            if let Some(e) = c.extr_col {
                for a in 0..3 {
                    self.diag.push_series(&c.keys[a], t_ns, t[a]);
                    self.diag.push_series(&c.keys[3 + a], t_ns, r[a]);
                }
                let var = |k: usize| (k..k + 3).map(|j| self.cov.variance(j)).sum::<f64>();
                let (st, sr) = (var(e).sqrt(), var(e + 3).sqrt());
                self.diag.push_series(&c.sigma_keys[0], t_ns, st);
                self.diag.push_series(&c.sigma_keys[1], t_ns, sr);
            }
            if c.intr_col.is_some() {
                let p = c.cam.params_array();
                for (key, v) in c.keys[6..].iter().zip(p) {
                    self.diag.push_series(key, t_ns, v.f64());
                }
            }
        }
    }

    /// One frame after initialization (Algorithm 1).
    fn process(&mut self, frame: &FeatureFrame, t_imu: i64) -> Result<(), BackendError> {
        let mut clock = StageClock::start();
        self.propagate_and_clone(t_imu)?;
        clock.lap(&mut self.diag, "propagation");
        let mut w = std::mem::take(&mut self.work);
        self.process_features(frame, t_imu, &mut clock, &mut w);
        self.work = w;
        Ok(())
    }

    /// Algorithm 1 after the propagation: feature selection, MSCKF and SLAM rows, SLAM
    /// initialization, the batched update and the marginalization, with the buffers `w`.
    fn process_features(
        &mut self,
        frame: &FeatureFrame,
        t_imu: i64,
        clock: &mut StageClock,
        w: &mut Work<S>,
    ) {
        // observations of this frame: SLAM re-observations and tracks
        w.slam_ids.clear();
        w.slam_ids
            .extend(self.slam.iter().enumerate().map(|(j, f)| (f.id, j)));
        w.seen.clear();
        w.slam_obs.clear();
        for (ci, obs) in frame.cams.iter().enumerate().take(self.cams.len()) {
            for o in obs {
                let ob = Obs {
                    t_ns: t_imu,
                    cam: ci,
                    uv: Vector2::new(o.uv[0], o.uv[1]),
                };
                w.seen.insert(o.id);
                if let Some(&j) = w.slam_ids.get(&o.id) {
                    w.slam_obs.push((j, ob));
                } else {
                    self.tracks
                        .entry(o.id)
                        .or_insert_with(|| w.track_vec())
                        .push(ob);
                }
            }
        }

        // feature selection (OpenVINS): lost, seen at the oldest clone, max tracks
        let full = self.clones.len() > self.cfg.max_clones;
        let t_oldest = self.clones.back().map(|c| c.t_ns).unwrap_or(i64::MIN);
        w.lost.clear();
        w.marg.clear();
        w.maxtrack.clear();
        for (&id, obs) in &self.tracks {
            // clone times seen by its best camera: a stereo track has two observations per
            // clone, and is a max track (OpenVINS) once one camera saw more than max_clones
            let n_clones = clones_seen(obs, self.cams.len());
            if !w.seen.contains(&id) {
                w.lost.push((n_clones, id));
            } else if n_clones > self.cfg.max_clones {
                w.maxtrack.push((n_clones, id));
            } else if full && obs.iter().any(|o| o.t_ns == t_oldest) {
                w.marg.push((n_clones, id));
            }
        }
        // SLAM candidates from the max tracks
        w.slam_new.clear();
        let slam_on = self.cfg.max_slam > 0
            && (t_imu - self.t_init_ns) as f64 * 1e-9 >= self.cfg.dt_slam_delay_s;
        if slam_on {
            w.maxtrack.sort_unstable();
            let room = self.cfg.max_slam.saturating_sub(self.slam.len());
            let take = room.min(self.cfg.max_slam_in_update);
            while w.slam_new.len() < take {
                match w.maxtrack.pop() {
                    Some((_, id)) => w.slam_new.push(id),
                    None => break,
                }
            }
        }
        w.msckf.clear();
        let min_len = self.cfg.min_track_len;
        w.msckf.extend(
            w.lost
                .iter()
                .chain(w.marg.iter())
                .chain(w.maxtrack.iter())
                .copied()
                // enough observations over all cameras (OpenVINS: 2, a stereo pair will do)
                .filter(|(_, id)| self.tracks.get(id).is_some_and(|o| o.len() >= min_len)),
        );
        w.msckf.sort_unstable_by(|a, b| b.cmp(a));
        w.msckf.truncate(self.cfg.max_msckf_in_update);

        // MSCKF rows
        let n0 = self.cov.dim();
        w.clear_rows(self.n_max.max(n0));
        let mut rejected = 0u64;
        let mut used = 0u64;
        for k in 0..w.msckf.len() {
            let id = w.msckf[k].1;
            // the used tracks leave the database (their vectors go back to the pool)
            let obs = self.tracks.remove(&id).unwrap_or_default();
            let ok = self.triangulate(&obs).and_then(|p| {
                let ps = p.map(S::c);
                self.feature_rows(&obs, &ps, &ps, n0, &mut w.hx, &mut w.hf, &mut w.r)?;
                Self::nullspace_project(&mut w.hx, &mut w.hf, &mut w.r, &mut w.cols, &mut w.v);
                Some(())
            });
            let m = 2 * obs.len();
            Work::<S>::recycle(&mut w.pool, obs);
            match ok {
                Some(()) if m > 3 => {
                    let dof = m - 3;
                    let mut cl = StageClock::start();
                    let h = w.hx.as_ref().submatrix(3, 0, m - 3, n0);
                    let r = w.r.as_ref().subrows(3, m - 3);
                    let pass = self.chi2_ok(h, r, dof);
                    cl.lap(&mut self.diag, "chi2");
                    if pass {
                        Work::push_rows(&mut w.h, &mut w.hr, &mut w.m, h, r);
                        used += 1;
                    } else {
                        rejected += 1;
                    }
                }
                _ => self.diag.count("msckf_triangulation_failed", 1),
            }
        }
        self.diag.count("chi2_rejected_msckf", rejected);
        self.diag.count("chi2_rejections", rejected);
        self.diag.count("msckf_features", used);
        // measurement compression: the MSCKF rows touch only the states before the SLAM features
        let c = self.slam_start();
        if self.cfg.compress_msckf && compress::pays(w.m, c, n0) {
            let m = w.m;
            let p = compress::compress_rows(&mut w.h, &mut w.hr, m, c, &mut w.cq, &mut w.cq_buf);
            w.h.truncate(p, w.h.ncols());
            w.hr.truncate(p);
            w.m = p;
            self.diag.count("msckf_rows_compressed", (m - p) as u64);
        }
        // the lost tracks leave the database
        for k in 0..w.lost.len() {
            if let Some(v) = self.tracks.remove(&w.lost[k].1) {
                Work::<S>::recycle(&mut w.pool, v);
            }
        }
        clock.lap(&mut self.diag, "msckf");

        // SLAM re-observations: one χ² test per feature over its observations in every camera
        // (2N dof, as OpenVINS), a failure counted once per frame
        w.slam_seen.clear();
        w.slam_seen.resize(self.slam.len(), false);
        w.slam_obs.sort_unstable_by_key(|&(j, o)| (j, o.cam));
        let (mut rej_slam, mut slam_tests, mut slam_tested_obs) = (0, 0, 0);
        let mut k0 = 0;
        while k0 < w.slam_obs.len() {
            let j = w.slam_obs[k0].0;
            let k1 = k0 + w.slam_obs[k0..].iter().take_while(|(i, _)| *i == j).count();
            w.slam_group.clear();
            w.slam_group
                .extend(w.slam_obs[k0..k1].iter().map(|&(_, ob)| ob));
            k0 = k1;
            w.slam_seen[j] = true;
            let f = self.slam[j];
            if self
                .feature_rows(
                    &w.slam_group,
                    &f.p_w,
                    &f.p_fej,
                    n0,
                    &mut w.hx,
                    &mut w.hf,
                    &mut w.r,
                )
                .is_none()
            {
                self.slam[j].fails += 1;
                continue;
            }
            let c = self.slam_start() + 3 * j;
            for row in 0..w.hx.nrows() {
                for b in 0..3 {
                    w.hx[(row, c + b)] = w.hf[(row, b)];
                }
            }
            slam_tests += 1;
            slam_tested_obs += w.slam_group.len() as u64;
            if self.chi2_ok(w.hx.as_ref(), w.r.as_ref(), w.hx.nrows()) {
                Work::push_rows(&mut w.h, &mut w.hr, &mut w.m, w.hx.as_ref(), w.r.as_ref());
            } else {
                self.slam[j].fails += 1;
                rej_slam += 1;
            }
        }
        self.diag.count("chi2_rejected_slam", rej_slam);
        self.diag.count("slam_chi2_tests", slam_tests);
        self.diag
            .count("slam_chi2_tested_observations", slam_tested_obs);
        self.diag.count("chi2_rejections", rej_slam);
        clock.lap(&mut self.diag, "slam_update");

        // SLAM delayed initialization, appended to the state (eqs. 24–27)
        let mut rej_init = 0;
        for k in 0..w.slam_new.len() {
            let id = w.slam_new[k];
            let Some(obs) = self.tracks.remove(&id) else {
                continue;
            };
            if self.slam_init_one(id, &obs, w, &mut rej_init) {
                Work::<S>::recycle(&mut w.pool, obs);
            } else {
                // not triangulated: the track stays (an MSCKF feature later)
                self.tracks.insert(id, obs);
            }
        }
        self.diag.count("chi2_rejected_slam_init", rej_init);
        self.diag.count("chi2_rejections", rej_init);
        self.diag
            .push_series("slam_features", t_imu, self.slam.len() as f64);
        clock.lap(&mut self.diag, "slam_init");

        // one batched update (eq. 29)
        self.batch_update(w, t_imu);
        clock.lap(&mut self.diag, "update");

        // marginalization: the oldest clone, lost SLAM features
        w.drop.clear();
        let mut drop_clone = None;
        if self.clones.len() > self.cfg.max_clones {
            let k = self.clones.len() - 1;
            let c = self.clone_start + 6 * k;
            drop_clone = Some(self.clones[k].t_ns);
            w.drop.extend(c..c + 6);
        }
        let s0 = self.slam_start();
        let mut kept = 0;
        for j in 0..self.slam.len() {
            let f = self.slam[j];
            if !w.slam_seen[j] || f.fails > 1 {
                w.drop.extend(s0 + 3 * j..s0 + 3 * j + 3);
            } else {
                self.slam[kept] = f;
                kept += 1;
            }
        }
        self.cov.marginalize(&w.drop);
        self.slam.truncate(kept);
        if let Some(t) = drop_clone {
            self.clones.pop_back();
            w.empty.clear();
            for (&id, obs) in self.tracks.iter_mut() {
                obs.retain(|o| o.t_ns != t);
                if obs.is_empty() {
                    w.empty.push(id);
                }
            }
            for k in 0..w.empty.len() {
                if let Some(v) = self.tracks.remove(&w.empty[k]) {
                    Work::<S>::recycle(&mut w.pool, v);
                }
            }
        }
        clock.lap(&mut self.diag, "marginalization");
        debug_assert_eq!(self.cov.dim(), self.slam_start() + 3 * self.slam.len());
    }

    /// The update with the stacked rows of `w` (eq. 29), applied to the state (the next frame
    /// clears the rows).
    fn batch_update(&mut self, w: &mut Work<S>, t_imu: i64) {
        let n = self.cov.dim();
        let m = w.m;
        if m > 0 {
            let h = w.h.as_ref().submatrix(0, 0, m, n);
            let r = w.hr.as_ref().subrows(0, m);
            match self.cov.update_into(h, r, &mut w.dx) {
                Ok(cond) => {
                    self.apply(&w.dx);
                    if self.cfg.record_cond && cond.is_finite() {
                        // SRF: cond(F) of the update (seed 000 Fig. 4, red); SRIF: cond(R) (black)
                        let key = if self.cfg.update == UpdateKind::Srif {
                            "cond_r"
                        } else {
                            "cond_f"
                        };
                        self.diag.push_series(key, t_imu, cond);
                    }
                    self.diag.count("update_rows", m as u64);
                }
                Err(e) => {
                    self.diag.count("update_failed", 1);
                    self.diag.push_event(format!("{t_imu}: update failed: {e}"));
                }
            }
        }
    }

    /// SLAM delayed initialization of track `id` (eqs. 24–27): triangulation, the χ² gate on
    /// its nullspace rows (2N dof as OpenVINS), the append into the state; its remaining rows
    /// join the update. `false`: no point or rows (the track is kept), `true`: the track was
    /// used or rejected.
    fn slam_init_one(&mut self, id: u64, obs: &[Obs], w: &mut Work<S>, rej_init: &mut u64) -> bool {
        let Some(p) = self.triangulate(obs) else {
            return false;
        };
        let p_s = p.map(S::c);
        let n = self.cov.dim();
        if self
            .feature_rows(obs, &p_s, &p_s, n, &mut w.hx, &mut w.hf, &mut w.r)
            .is_none()
        {
            return false;
        }
        // χ² on the projected rows (a copy: the append needs the unprojected ones)
        let m = w.hx.nrows();
        w.hx2.resize_with(m, n, |_, _| S::zero());
        w.hx2.copy_from(&w.hx);
        w.hf2.resize_with(m, 3, |_, _| S::zero());
        w.hf2.copy_from(&w.hf);
        w.r2.resize_with(m, |_| S::zero());
        w.r2.copy_from(&w.r);
        Self::nullspace_project(&mut w.hx2, &mut w.hf2, &mut w.r2, &mut w.cols, &mut w.v);
        let ok = m <= 3
            || self.chi2_ok(
                w.hx2.as_ref().submatrix(3, 0, m - 3, n),
                w.r2.as_ref().subrows(3, m - 3),
                2 * obs.len(),
            );
        if !ok {
            *rej_init += 1;
            return true;
        }
        match self
            .cov
            .append_feature_in_place(&mut w.hx, &mut w.hf, &mut w.r)
        {
            Ok(df) => {
                let p_new = Vector3::new(p_s.x + df[0], p_s.y + df[1], p_s.z + df[2]);
                self.slam.push(SlamFeature {
                    id,
                    p_w: p_new,
                    p_fej: p_s,
                    fails: 0,
                });
                w.slam_seen.push(true);
                self.diag.count("slam_initialized", 1);
                Work::push_rows(
                    &mut w.h,
                    &mut w.hr,
                    &mut w.m,
                    w.hx.as_ref().submatrix(0, 0, m - 3, n),
                    w.r.as_ref().subrows(0, m - 3),
                );
            }
            Err(_) => self.diag.count("slam_init_failed", 1),
        }
        true
    }
}

impl<S: SqrtScalar> Backend<S> for Filter<S> {
    fn name(&self) -> &'static str {
        "filter"
    }

    fn variant(&self) -> String {
        self.cfg.update.label().to_string()
    }

    fn add_imu(&mut self, sample: &ImuSample) -> Result<(), BackendError> {
        if let Some(l) = self.imu_buf.last()
            && sample.t_ns <= l.t_ns
        {
            return Err(BackendError::BadInput(format!(
                "IMU sample at {} ns is not after the previous one at {} ns",
                sample.t_ns, l.t_ns
            )));
        }
        self.imu_buf.push(*sample);
        // keep a few seconds (static init needs 1 s; propagation needs the last state time)
        let keep_from = if self.initialized {
            self.x.t_ns - 100_000_000
        } else {
            sample.t_ns - 2_000_000_000
        };
        if self.imu_buf.len() > IMU_BUF_MAX {
            let k = self.imu_buf.partition_point(|s| s.t_ns < keep_from);
            if k > 1 {
                self.imu_buf.drain(..k - 1);
            }
        }
        Ok(())
    }

    fn add_frame(&mut self, frame: &FeatureFrame) -> Result<Option<Estimate<S>>, BackendError> {
        let Some(last_imu) = self.imu_buf.last().map(|s| s.t_ns) else {
            return Ok(None);
        };
        let t_wanted = frame.t_ns + self.td_ns();
        let t_imu = t_wanted.min(last_imu);
        if t_wanted > last_imu {
            // the IMU does not reach the frame's IMU-clock time yet (the pipeline waits for
            // it, see `Backend::time_offset_ns`; only the end of a stream gets here): the clone
            // is taken at the last sample, off by the difference
            self.diag.count("frames_imu_clamped", 1);
        }
        if !self.initialized {
            if self.imu_buf.first().is_none_or(|s| s.t_ns > t_imu) {
                return Ok(None);
            }
            let Some(init) = self
                .init
                .try_init_frame::<S>(&self.imu_buf, t_imu, frame, false)
            else {
                if !self.diag.counters.contains_key("frames_before_init") {
                    let why = self.init.last_refusal().unwrap_or("no data yet");
                    self.diag
                        .push_event(format!("waiting to initialize at {t_imu} ns: {why}"));
                }
                self.diag.count("frames_before_init", 1);
                return Ok(None);
            };
            let s0 = init.state;
            self.x = s0;
            self.x_fej = (s0.t_w_i.t, s0.vel_w);
            self.initialized = true;
            self.t_init_ns = t_imu;
            self.diag.push_event(init.how);
            // first clone without propagation
            self.propagate_and_clone(t_imu)?;
            let w = &mut self.work;
            for (ci, obs) in frame.cams.iter().enumerate().take(self.cams.len()) {
                for o in obs {
                    let track = self.tracks.entry(o.id).or_insert_with(|| w.track_vec());
                    track.push(Obs {
                        t_ns: t_imu,
                        cam: ci,
                        uv: Vector2::new(o.uv[0], o.uv[1]),
                    });
                }
            }
            self.frames += 1;
            return Ok(Some(self.estimate(t_imu)));
        }
        if t_imu <= self.x.t_ns {
            return Err(BackendError::BadInput(format!(
                "frame at {} ns is not after the state at {} ns",
                frame.t_ns, self.x.t_ns
            )));
        }
        self.process(frame, t_imu)?;
        self.frames += 1;
        self.record_calibration(t_imu);
        let mut clock = StageClock::start();
        self.cov.track_health(
            &mut self.diag,
            t_imu,
            self.frames,
            self.cfg.health_eig_every,
        );
        clock.lap(&mut self.diag, "health");
        if !(self.x.t_w_i.t.iter().all(|v| v.finite())) {
            return Err(BackendError::Fatal("state is not finite".into()));
        }
        Ok(Some(self.estimate(t_imu)))
    }

    /// Drops the IMU state, clones, SLAM features, tracks and IMU samples; the covariance goes
    /// back to the prior. The calibration estimates (extrinsics, intrinsics, time offset) are
    /// kept as the new prior means: they describe the rig, not the motion.
    fn reset(&mut self, why: &str) {
        self.imu_buf.clear();
        self.initialized = false;
        self.x = NavState::identity(0);
        self.x_fej = (Vector3::zeros(), Vector3::zeros());
        self.clones.clear();
        self.slam.clear();
        self.tracks.clear();
        self.cov = Cov::from_sigmas(&self.sigma0, self.cfg.update);
        self.diag.count("resets", 1);
        self.diag.push_event(format!("reset: {why}"));
    }

    fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }

    /// The SLAM features in the state (MSCKF features have no position in it).
    fn landmarks(&self) -> Vec<Vector3<f64>> {
        self.slam.iter().map(|f| f.p_w.map(|v| v.f64())).collect()
    }
    /// The estimated time offset (the starting one when it is not estimated).
    fn time_offset_ns(&self) -> Option<i64> {
        Some(self.td_ns())
    }
}

/// Scalar values of the configuration (for `--print-config` and reports).
pub fn config_map(cfg: &FilterConfig) -> backend::ConfigMap {
    match serde_json::to_value(cfg) {
        Ok(serde_json::Value::Object(m)) => m.into_iter().collect::<BTreeMap<_, _>>(),
        _ => BTreeMap::new(),
    }
}
