//! The smoother's per-frame work (Basalt's `measure()`): IMU prediction, observations,
//! keyframes and triangulation, LM on the reduced camera system, outlier rejection and
//! marginalization, generic over the landmark elimination `B` (`--opt ns|sc`).

use crate::config::{MargKind, SmootherConfig};
use crate::problem::{
    CamRig, PairCache, PoseFactor, Prior, PriorForm, Scratch, VisionWeights, fill_block,
    gauge_directions, gauge_factor_into, imu_factor_into, landmark_cost, next_factor,
};
use crate::triangulate::triangulate;
use crate::window::{
    FULL_DIM, Frame, Frames, GaugePrior, Landmark, Obs, ObsPool, Order, POSE_DIM, SortedMap,
};
use backend::{Diagnostics, GaugeDeltas, GaugeEntry, InitRig, Initializer, StageClock};
use factors::InvDistLandmark;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Mat, Par};
use geometry::SE3;
use imu::{ImuNoise, NavState, Preintegration};
use measurement::{FeatureFrame, ImuSample};
use nalgebra::{SMatrix, Vector2, Vector3};
use rayon::prelude::*;
use sqrt::SqrtScalar;
use sqrt::linearization::LandmarkLinearization;
use sqrt::marg::{RankThreshold, SqrtPrior};
use sqrt::rcs::{Rcs, RcsWorkspace, SolveWorkspace, accumulate, solve_damped};
use std::sync::Mutex;

/// A Hessian-form prior whose `λ_min / λ_max` is below this is counted as indefinite
/// (`counters["prior_indefinite"]`): far beyond the f64 eigen solver's own error (about 1e-15
/// relative, what a singular but semidefinite `H` shows), within f32 rounding (1e-7).
pub const PRIOR_INDEFINITE_REL: f64 = -1e-10;

/// Why a frame could not be processed.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameError {
    /// Skip this frame, go on.
    Skip(String),
    /// Not initialized yet (no estimate for this frame).
    NotReady,
    /// Cannot go on.
    Fatal(String),
}

/// Window, workspaces and diagnostics of one smoother run.
pub struct Engine<S: SqrtScalar, B: LandmarkLinearization<S>> {
    cfg: SmootherConfig,
    rig: CamRig<S>,
    noise: Option<ImuNoise>,
    gravity: Vector3<S>,
    vo: bool,
    full_dim: usize,
    time_offset_ns: i64,
    init: Initializer,
    imu_buf: Vec<ImuSample>,
    frames: Frames<S>,
    preint: SortedMap<i64, (Preintegration<S>, SMatrix<S, 9, 9>)>,
    landmarks: SortedMap<u64, Landmark<S>>,
    tracks: SortedMap<u64, Vec<Obs<S>>>,
    obs_pool: ObsPool<S>,
    prior: Option<Prior<S>>,
    gauge: Option<GaugePrior<S>>,
    frames_after_kf: usize,
    /// Feature ids of the newest frame, sorted.
    current_ids: Vec<u64>,
    blocks: Vec<B>,
    block_ids: Vec<u64>,
    block_ok: Vec<bool>,
    block_cost: Vec<f64>,
    scratch: Vec<Mutex<Scratch<S>>>,
    lin: Linearization<S>,
    dx: Vec<S>,
    bs: Vec<Option<Vector3<S>>>,
    lm_ids: Vec<u64>,
    lm_cost: Vec<f64>,
    dead: Vec<u64>,
    tri_ids: Vec<u64>,
    prior_buf: Vec<S>,
    prior_g: Mat<S>,
    marg_bufs: Option<Box<MargBuffers<S, B>>>,
    pairs: PairCache<S>,
    rcs: Rcs<S>,
    rcs_ws: RcsWorkspace<S>,
    solve_ws: SolveWorkspace<S>,
    addjr_buf: MemBuffer,
    addjr_cols: usize,
    pool: Option<rayon::ThreadPool>,
    rng_state: u64,
    /// Marginalizations so far (the gauge diagnostics run at every `gauge_every`-th).
    margs: u64,
    /// Diagnostics of the run.
    pub diag: Diagnostics,
}

/// Everything a linearization holds for the LM inner loop (reused frame to frame).
struct Linearization<S: SqrtScalar> {
    order: Order,
    /// Pose factors; the first `n_pf` are this linearization's.
    pose_factors: Vec<PoseFactor<S>>,
    n_pf: usize,
    prior_delta: Vec<S>,
    cost: f64,
    /// Σ of the blocks' model decrease at `δx = 0` (landmarks at their optimum).
    eliminated_decrease: f64,
}

impl<S: SqrtScalar> Default for Linearization<S> {
    fn default() -> Self {
        Self {
            order: Order::default(),
            pose_factors: Vec::new(),
            n_pf: 0,
            prior_delta: Vec::new(),
            cost: 0.0,
            eliminated_decrease: 0.0,
        }
    }
}

/// Reused buffers of a marginalization: the frame and landmark sets (sorted vectors), the
/// column map, the landmark blocks and IMU factors of the problem, the stacked `[J | r]`, the
/// flat-QR scratch and the spare prior the new one is written into.
struct MargBuffers<S: SqrtScalar, B> {
    full: Vec<i64>,
    marg_all: Vec<i64>,
    convert: Vec<i64>,
    kfs: Vec<i64>,
    drop_kf: Vec<i64>,
    cands: Vec<i64>,
    lm_marg: Vec<u64>,
    aom: Vec<(i64, usize)>,
    cols: Vec<usize>,
    col_start: Vec<usize>,
    kept: Vec<(i64, usize)>,
    order: Order,
    blocks: Vec<B>,
    pfs: Vec<PoseFactor<S>>,
    prior_delta: Vec<S>,
    prior_cols: Vec<usize>,
    stacked: Mat<S>,
    cmap: Vec<usize>,
    re: Vec<S>,
    qr_buf: MemBuffer,
    qr_cap: (usize, usize),
    spare: SqrtPrior<S>,
    delta: Vec<S>,
}

impl<S: SqrtScalar, B> Default for MargBuffers<S, B> {
    fn default() -> Self {
        Self {
            full: Vec::new(),
            marg_all: Vec::new(),
            convert: Vec::new(),
            kfs: Vec::new(),
            drop_kf: Vec::new(),
            cands: Vec::new(),
            lm_marg: Vec::new(),
            aom: Vec::new(),
            cols: Vec::new(),
            col_start: Vec::new(),
            kept: Vec::new(),
            order: Order::default(),
            blocks: Vec::new(),
            pfs: Vec::new(),
            prior_delta: Vec::new(),
            prior_cols: Vec::new(),
            stacked: Mat::zeros(0, 0),
            cmap: Vec::new(),
            re: Vec::new(),
            qr_buf: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            qr_cap: (0, 0),
            spare: SqrtPrior {
                j: Mat::zeros(0, 0),
                r: Vec::new(),
            },
            delta: Vec::new(),
        }
    }
}

/// Landmarks one marginalization is reserved for (lost ones and those of a dropped keyframe).
const MARG_LANDMARKS: usize = 4096;

/// Rows of `[J | r]` one marginalization has room for before it grows (its landmarks' nullspace
/// rows, the IMU factors and the old prior; a few hundred on the simulated sequences).
const MARG_ROWS: usize = 1024;

/// Landmark blocks one marginalization has ready (the rendered and simulated sequences
/// marginalize up to ~32 landmarks at once; beyond, the blocks double).
const MARG_BLOCKS: usize = 64;

/// Frames the window holds at most: `max_states + max_kfs`, and the one being added.
fn window_frames(cfg: &SmootherConfig) -> usize {
    cfg.max_states + cfg.max_kfs + 1
}

/// Columns of a state vector over a window of `frames` frames (every frame full, one more
/// being added): a bound on the prior's size.
fn window_dims(frames: usize) -> usize {
    (frames + 1) * FULL_DIM
}

/// A landmark block with room for `obs` observations of `poses` poses.
fn reserved_block<S: SqrtScalar, B: LandmarkLinearization<S>>(obs: usize, poses: usize) -> B {
    let mut b = B::default();
    b.block_mut().reserve(obs, poses);
    b
}

impl<S: SqrtScalar, B: LandmarkLinearization<S>> MargBuffers<S, B> {
    /// Buffers reserved for a window of at most `frames` frames of `cams` cameras: the frame
    /// and column lists and the spare prior to their bounds, the landmark list for
    /// [`MARG_LANDMARKS`], [`MARG_BLOCKS`] landmark blocks of the largest size, and the
    /// stacked rows with the flat QR's workspace for [`MARG_ROWS`] (beyond, they grow with
    /// headroom). A buffer left to grow to its high-water mark allocates on whichever frame
    /// first needs more, and which frame that is depends on the machine's rounding.
    fn reserved(frames: usize, cams: usize) -> Self {
        let mut b = Self {
            blocks: (0..MARG_BLOCKS)
                .map(|_| reserved_block(frames * cams, frames))
                .collect(),
            ..Self::default()
        };
        // the lists hold the window's frames, plus one more while a frame is being added
        let (dims, frames) = (window_dims(frames), frames + 1);
        for v in [
            &mut b.full,
            &mut b.marg_all,
            &mut b.convert,
            &mut b.kfs,
            &mut b.drop_kf,
            &mut b.cands,
        ] {
            v.reserve(frames);
        }
        b.aom.reserve(frames);
        b.order.slots.reserve(frames);
        b.col_start.reserve(frames);
        b.kept.reserve(frames);
        b.cmap.reserve(frames);
        b.lm_marg.reserve(MARG_LANDMARKS);
        for v in [&mut b.cols, &mut b.prior_cols] {
            v.reserve(dims);
        }
        b.prior_delta.reserve(dims);
        b.re.reserve(dims);
        sqrt::util::reserve_with_headroom(&mut b.spare.j, dims, dims);
        b.spare.r.reserve(dims);
        b.delta.reserve(dims);
        // the stacked rows and the flat QR's workspace for MARG_ROWS rows
        let cols = (dims + 1).next_multiple_of(16);
        b.stacked.reserve(MARG_ROWS, cols);
        b.qr_cap = (MARG_ROWS, cols);
        b.qr_buf = MemBuffer::new(sqrt::marg::flat_qr_marginalize_scratch::<S>(
            MARG_ROWS, cols,
        ));
        b
    }
}

impl<S: SqrtScalar, B: LandmarkLinearization<S>> Engine<S, B> {
    /// A new engine.
    pub fn new(
        cfg: SmootherConfig,
        rig: CamRig<S>,
        noise: Option<ImuNoise>,
        vo: bool,
        time_offset_ns: i64,
        mut init: Initializer,
    ) -> Self {
        // dynamic initialization unprojects with the same cameras (in f64)
        init.set_rig(InitRig {
            cams: rig.cams.iter().map(|c| c.cast()).collect(),
            t_i_c: rig.t_i_c.iter().map(|t| t.cast()).collect(),
            gravity: imu::gravity_w::<f64>().norm(),
        });
        let (window_frames, n_cams) = (window_frames(&cfg), rig.cams.len());
        let pool = (cfg.threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(cfg.threads)
                .build()
                .expect("rayon pool")
        });
        let nscratch = cfg.threads.max(1);
        // one observation per frame and camera (one spare frame)
        let obs_cap = (window_frames + 1) * n_cams;
        Self {
            full_dim: if vo { POSE_DIM } else { FULL_DIM },
            cfg,
            rig,
            noise,
            gravity: imu::gravity_w(),
            vo,
            time_offset_ns,
            init,
            imu_buf: Vec::new(),
            frames: SortedMap::new(),
            preint: SortedMap::new(),
            landmarks: SortedMap::new(),
            tracks: SortedMap::new(),
            obs_pool: ObsPool::new(obs_cap),
            prior: None,
            gauge: None,
            frames_after_kf: 0,
            current_ids: Vec::new(),
            blocks: Vec::new(),
            block_ids: Vec::new(),
            block_ok: Vec::new(),
            block_cost: Vec::new(),
            scratch: (0..nscratch)
                .map(|_| Mutex::new(Scratch::with_capacity(window_frames * n_cams)))
                .collect(),
            lin: {
                let mut l = Linearization::default();
                l.order.slots.reserve(window_frames + 1);
                l
            },
            dx: Vec::new(),
            bs: Vec::new(),
            lm_ids: Vec::new(),
            lm_cost: Vec::new(),
            dead: Vec::new(),
            tri_ids: Vec::new(),
            prior_buf: Vec::new(),
            prior_g: Mat::zeros(0, 0),
            marg_bufs: Some(Box::new(MargBuffers::reserved(window_frames, n_cams))),
            pairs: PairCache::default(),
            rcs: Rcs::zeros(0),
            rcs_ws: RcsWorkspace::default(),
            solve_ws: SolveWorkspace::default(),
            addjr_buf: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            addjr_cols: 0,
            pool,
            rng_state: 0x9E37_79B9_7F4A_7C15,
            margs: 0,
            diag: Diagnostics::default(),
        }
    }

    /// Drops the window (frames, landmarks, tracks, prior, IMU samples) and starts over: the
    /// next frame initializes again through the [`Initializer`]. The diagnostics, the thread
    /// pool and the scratch buffers are kept; `why` is added to the events.
    pub fn reset(&mut self, why: &str) {
        let mut cfg = self.cfg.clone();
        cfg.threads = 1; // no second pool: this one's is moved over
        let mut fresh = Self::new(
            cfg,
            self.rig.clone(),
            self.noise,
            self.vo,
            self.time_offset_ns,
            self.init.clone(),
        );
        fresh.cfg.threads = self.cfg.threads;
        fresh.pool = self.pool.take();
        fresh.scratch = std::mem::take(&mut self.scratch);
        fresh.rng_state = self.rng_state;
        fresh.margs = self.margs;
        fresh.diag = std::mem::take(&mut self.diag);
        fresh.diag.count("resets", 1);
        fresh.diag.push_event(format!("reset: {why}"));
        *self = fresh;
    }

    /// Feeds an IMU sample.
    pub fn add_imu(&mut self, s: &ImuSample) -> Result<(), FrameError> {
        if self.vo {
            return Ok(());
        }
        if let Some(last) = self.imu_buf.last()
            && s.t_ns <= last.t_ns
        {
            self.diag.count("imu_out_of_order", 1);
            return Err(FrameError::Skip(format!(
                "IMU sample at {} ns is not after the previous one at {} ns",
                s.t_ns, last.t_ns
            )));
        }
        if !(s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite())) {
            self.diag.count("imu_non_finite", 1);
            return Err(FrameError::Skip(format!(
                "IMU sample at {} ns is not finite",
                s.t_ns
            )));
        }
        self.imu_buf.push(*s);
        Ok(())
    }

    /// Processes one frame; returns the newest state.
    pub fn add_frame(&mut self, frame: &FeatureFrame) -> Result<NavState<S>, FrameError> {
        let t = frame.t_ns + self.time_offset_ns;
        if frame.cams.len() > self.rig.cams.len() {
            return Err(FrameError::Fatal(format!(
                "frame at {} ns has {} cameras, the calibration {}",
                frame.t_ns,
                frame.cams.len(),
                self.rig.cams.len()
            )));
        }
        if let Some((&last, _)) = self.frames.iter().next_back()
            && t <= last
        {
            self.diag.count("frames_out_of_order", 1);
            return Err(FrameError::Skip(format!(
                "frame at {} ns is not after the previous one at {last} ns",
                frame.t_ns
            )));
        }
        let mut clock = StageClock::start();
        let state = if self.frames.is_empty() {
            self.initialize(t, frame)?
        } else {
            self.predict(t)?
        };
        clock.lap(&mut self.diag, "predict");
        self.frames.insert(t, Frame::new(state, true));
        if self.prior.is_none() {
            self.init_prior(t);
        }
        self.add_observations(t, frame);
        self.keyframe_and_triangulate(t);
        clock.lap(&mut self.diag, "observations");
        self.optimize()?;
        let mut clock = StageClock::start();
        self.remove_outliers();
        clock.lap(&mut self.diag, "outliers");
        let marginalized = self.marginalize()?;
        clock.lap(&mut self.diag, "marginalize");
        if marginalized {
            self.margs += 1;
        }
        let every = self.cfg.gauge_every.max(1) as u64;
        if marginalized && self.cfg.gauge_diagnostics && (self.margs - 1).is_multiple_of(every) {
            // diagnostics, in f64 whatever the run precision; timed apart from the estimator
            let prior = self.prior.take().unwrap();
            self.gauge_diagnostics(&prior, t);
            self.prior = Some(prior);
            clock.lap(&mut self.diag, "gauge_diagnostics");
        }
        let s = self.frames[&t].state;
        if !(s.t_w_i.t.iter().chain(s.vel_w.iter()).all(|v| v.finite())) {
            return Err(FrameError::Fatal(format!(
                "state became non-finite at {} ns",
                frame.t_ns
            )));
        }
        Ok(s)
    }

    /// The first state ([`backend::Initializer`]: ground truth, the IMU at rest, the platform
    /// moving over a window of frames, or the identity for VO); [`FrameError::NotReady`]
    /// until it has one.
    fn initialize(&mut self, t: i64, frame: &FeatureFrame) -> Result<NavState<S>, FrameError> {
        match self
            .init
            .try_init_frame::<S>(&self.imu_buf, t, frame, self.vo)
        {
            Some(i) => {
                self.diag.push_event(i.how);
                Ok(i.state)
            }
            None => {
                if !self.diag.counters.contains_key("frames_before_init") {
                    let why = self.init.last_refusal().unwrap_or("no data yet");
                    self.diag
                        .events
                        .push(format!("waiting to initialize at {t} ns: {why}"));
                }
                self.diag.count("frames_before_init", 1);
                // keep the IMU history bounded while waiting for a rest window
                let keep_from = t - 2_000_000_000;
                let k = self.imu_buf.partition_point(|s| s.t_ns < keep_from);
                self.imu_buf.drain(..k);
                Err(FrameError::NotReady)
            }
        }
    }

    fn init_prior(&mut self, t: i64) {
        let s = self.frames[&t].state;
        self.gauge = Some(GaugePrior {
            t_ns: t,
            pose: s.t_w_i,
            sqrt_w: S::c(self.cfg.init_pose_weight.sqrt()),
            full_pose: self.vo,
        });
        let dim = self.full_dim;
        let form = if self.vo {
            match self.cfg.marg {
                MargKind::Sc => PriorForm::Hessian {
                    h: Mat::zeros(dim, dim),
                    b: Mat::zeros(dim, 1),
                },
                _ => PriorForm::Sqrt {
                    j: Mat::zeros(0, dim),
                    r: Vec::new(),
                },
            }
        } else {
            // bias priors (Basalt puts the gyro weight on the accel bias and vice versa; we
            // put each weight on its own bias)
            let mut j = Mat::<S>::zeros(6, dim);
            let (wg, wa) = (
                self.cfg.init_bg_weight.sqrt(),
                self.cfg.init_ba_weight.sqrt(),
            );
            for i in 0..3 {
                j[(i, 9 + i)] = S::c(wg);
                j[(3 + i, 12 + i)] = S::c(wa);
            }
            match self.cfg.marg {
                MargKind::Sc => {
                    let h = j.transpose() * &j;
                    PriorForm::Hessian {
                        h,
                        b: Mat::zeros(dim, 1),
                    }
                }
                _ => PriorForm::Sqrt {
                    j,
                    r: vec![S::zero(); 6],
                },
            }
        };
        self.frames.get_mut(&t).unwrap().set_linearized();
        let mut form = form;
        if let PriorForm::Sqrt { j, r } = &mut form {
            // room for a prior over the whole window (the marginalization swaps it with the
            // spare, reserved alike)
            let n = window_dims(window_frames(&self.cfg));
            sqrt::util::reserve_with_headroom(j, n, n);
            r.reserve(n);
        }
        self.prior = Some(Prior {
            form,
            frames: vec![(t, dim)],
        });
    }

    fn predict(&mut self, t: i64) -> Result<NavState<S>, FrameError> {
        let (&tl, last) = self.frames.iter().next_back().unwrap();
        let last = last.state;
        if self.vo {
            // constant velocity on poses
            let mut it = self.frames.iter().rev();
            it.next();
            let pose = match it.next() {
                Some((&tp, prev)) => {
                    let rel = prev.state.t_w_i.inverse() * last.t_w_i;
                    let u = (t - tl) as f64 / (tl - tp) as f64;
                    let xi = rel.log() * S::c(u);
                    last.t_w_i * SE3::exp(&xi)
                }
                None => last.t_w_i,
            };
            return Ok(NavState {
                t_ns: t,
                t_w_i: pose,
                ..last
            });
        }
        let noise = self.noise.expect("VIO has IMU noise");
        let pre = Preintegration::integrate(
            &self.imu_buf,
            tl,
            t,
            last.bias_gyro,
            last.bias_accel,
            &noise,
        )
        .map_err(|e| {
            self.diag.count("imu_not_covered", 1);
            FrameError::Skip(format!("frame at {t} ns: {e}"))
        })?;
        let l = pre
            .sqrt_info()
            .map_err(|e| FrameError::Skip(e.to_string()))?;
        let s = pre.predict(&last, &self.gravity);
        self.preint.insert(tl, (pre, l));
        // keep one sample at or before t
        let k = self.imu_buf.partition_point(|s| s.t_ns <= t);
        if k > 1 {
            self.imu_buf.drain(..k - 1);
        }
        Ok(NavState { t_ns: t, ..s })
    }

    fn add_observations(&mut self, t: i64, frame: &FeatureFrame) {
        self.current_ids.clear();
        for (cam, obs) in frame.cams.iter().enumerate() {
            for o in obs {
                if !(o.uv[0].is_finite() && o.uv[1].is_finite()) {
                    self.diag.count("obs_non_finite", 1);
                    continue;
                }
                let ob = Obs {
                    t_ns: t,
                    cam,
                    uv: Vector2::new(S::c(o.uv[0]), S::c(o.uv[1])),
                };
                self.current_ids.push(o.id);
                if let Some(l) = self.landmarks.get_mut(&o.id) {
                    if !l.obs.iter().any(|x| x.t_ns == t && x.cam == cam) {
                        l.obs.push(ob);
                    }
                } else if let Some(tr) = self.tracks.get_mut(&o.id) {
                    tr.push(ob);
                } else {
                    let mut tr = self.obs_pool.take();
                    tr.push(ob);
                    self.tracks.insert(o.id, tr);
                }
            }
        }
        self.current_ids.sort_unstable();
        self.current_ids.dedup();
        // tracks not seen now can never be triangulated at a keyframe: drop them
        let (cur, pool) = (&self.current_ids, &mut self.obs_pool);
        self.tracks
            .retain_recycle(|id, _| cur.binary_search(id).is_ok(), |v| pool.give(v));
    }

    fn keyframe_and_triangulate(&mut self, t: i64) {
        let mut connected = 0usize;
        let mut new = 0usize;
        for id in &self.current_ids {
            let in_cam0 = |obs: &[Obs<S>]| obs.iter().any(|o| o.t_ns == t && o.cam == 0);
            if let Some(l) = self.landmarks.get(id) {
                if in_cam0(&l.obs) {
                    connected += 1;
                }
            } else if let Some(tr) = self.tracks.get(id)
                && in_cam0(tr)
            {
                new += 1;
            }
        }
        let first = self.frames.len() == 1;
        let ratio = connected as f64 / (connected + new).max(1) as f64;
        let take = first
            || (ratio < self.cfg.new_kf_keypoints_thresh
                && self.frames_after_kf > self.cfg.min_frames_after_kf)
            || (connected < 10 && new > 0 && self.frames_after_kf > 0);
        if !take {
            self.frames_after_kf += 1;
            return;
        }
        self.frames_after_kf = 0;
        self.frames.get_mut(&t).unwrap().is_kf = true;
        self.diag.count("keyframes", 1);
        let mut ids = std::mem::take(&mut self.tri_ids);
        ids.clear();
        ids.extend(self.tracks.keys().copied());
        let mut made = 0u64;
        for &id in &ids {
            let tr = &self.tracks[&id];
            let Some(host) = tr.iter().find(|o| o.t_ns == t && o.cam == 0).copied() else {
                continue;
            };
            // the candidate with the largest baseline
            let fh = &self.frames[&t];
            let t_w_ch = fh.state.t_w_i * self.rig.t_i_c[0];
            let mut best: Option<(S, Vector3<S>)> = None;
            for o in tr {
                if o.t_ns == t && o.cam == 0 {
                    continue;
                }
                let Some(fo) = self.frames.get(&o.t_ns) else {
                    continue;
                };
                let t_w_co = fo.state.t_w_i * self.rig.t_i_c[o.cam];
                let t_ch_co = t_w_ch.inverse() * t_w_co;
                let base = t_ch_co.t.norm();
                if base.f64() < self.cfg.min_triangulation_dist {
                    continue;
                }
                let (Some(bh), Some(bo)) = (
                    self.rig.cams[0].unproject(&host.uv),
                    self.rig.cams[o.cam].unproject(&o.uv),
                ) else {
                    continue;
                };
                if let Some(p) = triangulate(&bh, &bo, &t_ch_co)
                    && best.as_ref().is_none_or(|(b, _)| base > *b)
                {
                    best = Some((base, p));
                }
            }
            let Some((_, p_h)) = best else {
                continue;
            };
            let lm = InvDistLandmark::from_point(&p_h);
            let rho = lm.inv_dist.f64();
            let ok = rho > 0.0 && rho < self.cfg.max_inv_dist && lm.dir.iter().all(|v| v.finite());
            if !ok {
                continue;
            }
            // the track's vector becomes the landmark's, host observation first
            let mut obs = self.tracks.remove(&id).unwrap();
            obs.retain(|o| !(o.t_ns == t && o.cam == 0));
            obs.insert(0, host);
            self.landmarks.insert(id, Landmark::new((t, 0), lm, obs));
            made += 1;
        }
        self.tri_ids = ids;
        self.diag.count("landmarks_created", made);
    }

    /// The largest landmark block the window can hold: one observation per frame and camera
    /// (the window holds at most `max_states + max_kfs + 1` frames).
    fn max_block_size(&self) -> (usize, usize) {
        let frames = window_frames(&self.cfg);
        (frames * self.rig.cams.len(), frames)
    }

    fn weights(&self) -> VisionWeights {
        VisionWeights {
            sigma: self.cfg.obs_std_dev,
            huber: self.cfg.obs_huber_thresh,
        }
    }

    /// Linearizes the whole window at the current estimate into `lin` (its buffers reused;
    /// landmark blocks factored in place).
    fn linearize(&mut self, lin: &mut Linearization<S>) -> Result<(), FrameError> {
        lin.order.set_window(&self.frames, self.full_dim);
        let w = self.weights();
        // landmark blocks
        self.block_ids.clear();
        self.block_ids.extend(self.landmarks.keys().copied());
        let nb = self.block_ids.len();
        if self.blocks.len() < nb {
            // with headroom: a window holding more landmarks than any before is rare once
            // it has filled
            let (obs, poses) = self.max_block_size();
            let n = sqrt::util::with_headroom(nb);
            self.block_ok.reserve(n);
            self.block_cost.reserve(n);
            self.blocks.resize_with(n, || reserved_block(obs, poses));
        }
        self.block_ok.clear();
        self.block_ok.resize(nb, false);
        self.block_cost.clear();
        self.block_cost.resize(nb, 0.0);
        let t_lin = std::time::Instant::now();
        self.pairs
            .rebuild(&lin.order, &self.frames, self.landmarks.values(), &self.rig);
        let (pairs, landmarks, rig, order) = (&self.pairs, &self.landmarks, &self.rig, &lin.order);
        let ids = &self.block_ids;
        let work = |blk: &mut B, id: &u64, sc: &mut Scratch<S>| {
            fill_block(blk, &landmarks[id], order, pairs, rig, &w, sc)
        };
        let mut factor_s = 0.0;
        match &self.pool {
            None => {
                let sc = self.scratch[0].get_mut().expect("scratch lock");
                sc.factor_s = 0.0;
                let jobs = self.blocks[..nb]
                    .iter_mut()
                    .zip(ids)
                    .zip(self.block_ok.iter_mut())
                    .zip(self.block_cost.iter_mut());
                for (((blk, id), ok), c) in jobs {
                    if let Some(e) = work(blk, id, sc) {
                        *ok = true;
                        *c = e;
                    }
                }
                factor_s = sc.factor_s;
            }
            Some(pool) => {
                // one scratch per worker thread, found by the worker's index in the pool
                let scratch = &self.scratch;
                pool.install(|| {
                    self.blocks[..nb]
                        .par_iter_mut()
                        .zip(ids.par_iter())
                        .zip(self.block_ok.par_iter_mut())
                        .zip(self.block_cost.par_iter_mut())
                        .for_each(|(((blk, id), ok), c)| {
                            let k = rayon::current_thread_index().unwrap_or(0) % scratch.len();
                            let mut sc = scratch[k].lock().expect("scratch lock");
                            if let Some(e) = work(blk, id, &mut sc) {
                                *ok = true;
                                *c = e;
                            }
                        })
                });
            }
        }
        // split the landmark pass into filling (linearize) and elimination (nullspace QR or
        // Schur factor); with worker threads the elimination share is not measured
        let wall = t_lin.elapsed().as_secs_f64();
        let f = if self.pool.is_none() {
            (factor_s / wall.max(1e-12)).min(1.0)
        } else {
            0.0
        };
        self.diag.add_stage("linearize", 1e3 * wall * (1.0 - f));
        self.diag.add_stage("nullspace_qr", 1e3 * wall * f);
        let t_pose = std::time::Instant::now();
        // summed in landmark order whatever the thread count (bit-identical results)
        let mut cost: f64 = self.block_cost.iter().sum();
        // pose factors
        lin.n_pf = 0;
        if !self.vo {
            let noise = self.noise.expect("VIO has IMU noise");
            let mut prev: Option<i64> = None;
            for (&tj, fj) in self.frames.iter().filter(|(_, f)| f.full) {
                let Some(ti) = prev.replace(tj) else {
                    continue;
                };
                let Some((pre, l)) = self.preint.get(&ti) else {
                    return Err(FrameError::Fatal(format!(
                        "internal: no IMU factor between {ti} and {tj} ns"
                    )));
                };
                let (si, sj) = (lin.order.slot(ti).unwrap(), lin.order.slot(tj).unwrap());
                let groups = [(si.offset, FULL_DIM), (sj.offset, FULL_DIM)];
                let f = next_factor(&mut lin.pose_factors, &mut lin.n_pf);
                imu_factor_into(
                    f,
                    pre,
                    l,
                    &noise,
                    &self.gravity,
                    &self.frames[&ti],
                    fj,
                    groups,
                )
                .map_err(|e| FrameError::Fatal(e.to_string()))?;
                cost += f.cost();
            }
        }
        if let Some(g) = &self.gauge {
            let s = lin.order.slot(g.t_ns).unwrap().offset;
            let f = next_factor(&mut lin.pose_factors, &mut lin.n_pf);
            gauge_factor_into(f, g, &self.frames[&g.t_ns], s);
            cost += f.cost();
        }
        let prior = self.prior.as_ref().expect("prior set at the first frame");
        if !prior.matches(&lin.order) {
            return Err(FrameError::Fatal(
                "internal: the prior's frames are not the leading frames of the window".into(),
            ));
        }
        prior.delta_into(&self.frames, &mut lin.prior_delta);
        cost += prior.cost(&self.frames, &mut self.prior_buf);
        lin.cost = cost;
        self.diag
            .add_stage("imu_prior_factors", 1e3 * t_pose.elapsed().as_secs_f64());
        Ok(())
    }

    /// The undamped RCS `(H, b)` of a linearization.
    fn build_rcs(&mut self, lin: &mut Linearization<S>) -> Result<(), FrameError> {
        let n = lin.order.n;
        let fatal = |e: sqrt::smoother_error::SmootherError| FrameError::Fatal(e.to_string());
        let nb = self.block_ids.len();
        let par = Par::rayon(self.cfg.threads.max(1));
        if self.addjr_cols < n {
            // with headroom, as the RCS's own buffers (`sqrt::util::resize_zeroed`)
            self.addjr_cols = sqrt::util::with_headroom(n);
            self.addjr_buf = MemBuffer::new(Rcs::<S>::add_jr_scratch(self.addjr_cols));
        }
        // keep only successfully factored blocks, compacted to the front in id order
        let mut k = 0;
        for i in 0..nb {
            if self.block_ok[i] {
                self.blocks.swap(k, i);
                self.block_ids.swap(k, i);
                self.block_ok.swap(k, i);
                k += 1;
            }
        }
        self.block_ids.truncate(k);
        self.block_ok.truncate(k);
        lin.eliminated_decrease = self.blocks[..k]
            .iter()
            .map(|b| b.eliminated_decrease())
            .sum();
        let (blocks, ws, rcs) = (&self.blocks[..k], &mut self.rcs_ws, &mut self.rcs);
        match &self.pool {
            None => accumulate(blocks, n, ws, rcs, Par::Seq),
            Some(pool) => pool.install(|| accumulate(blocks, n, ws, rcs, par)),
        }
        .map_err(fatal)?;
        for f in &lin.pose_factors[..lin.n_pf] {
            let r = faer::MatRef::from_column_major_slice(&f.r, f.r.len(), 1);
            self.rcs
                .add_jr(
                    &f.groups,
                    f.j.as_ref(),
                    r,
                    MemStack::new(&mut self.addjr_buf),
                )
                .map_err(fatal)?;
        }
        let prior = self.prior.as_ref().unwrap();
        match &prior.form {
            PriorForm::Sqrt { j, r } => {
                if j.nrows() > 0 {
                    let re = &mut self.prior_buf;
                    re.clear();
                    re.extend_from_slice(r);
                    sqrt::marg::shift_prior(j.as_ref(), re, &lin.prior_delta);
                    let rm = faer::MatRef::from_column_major_slice(re, re.len(), 1);
                    self.rcs
                        .add_jr(
                            &[(0, prior.n())],
                            j.as_ref(),
                            rm,
                            MemStack::new(&mut self.addjr_buf),
                        )
                        .map_err(fatal)?;
                }
            }
            PriorForm::Hessian { h, b } => {
                let g = &mut self.prior_g;
                sqrt::util::resize_zeroed(g, b.nrows(), 1);
                g.copy_from(b);
                for c in 0..lin.prior_delta.len() {
                    for i in 0..g.nrows() {
                        g[(i, 0)] += h[(i, c)] * lin.prior_delta[c];
                    }
                }
                self.rcs.add_hb(0, h.as_ref(), g.as_ref()).map_err(fatal)?;
            }
        }
        Ok(())
    }

    /// Model cost decrease of the pose factors and the prior for `dx`, by rows (tests: the
    /// optimizer takes it from the RCS).
    #[cfg(test)]
    fn pose_model_decrease(&self, lin: &Linearization<S>, dx: &[S]) -> f64 {
        let mut dec: f64 = lin.pose_factors[..lin.n_pf]
            .iter()
            .map(|f| f.model_decrease(dx))
            .sum();
        let prior = self.prior.as_ref().unwrap();
        let np = prior.n();
        let d = &dx[..np];
        match &prior.form {
            PriorForm::Sqrt { j, r } => {
                for i in 0..j.nrows() {
                    let mut q = 0.0;
                    let mut r0 = r[i].f64();
                    for c in 0..np {
                        q += j[(i, c)].f64() * d[c].f64();
                        r0 += j[(i, c)].f64() * lin.prior_delta[c].f64();
                    }
                    dec -= q * (r0 + 0.5 * q);
                }
            }
            PriorForm::Hessian { h, b } => {
                for i in 0..np {
                    let mut hd = 0.0;
                    let mut g = b[(i, 0)].f64();
                    for c in 0..np {
                        hd += h[(i, c)].f64() * d[c].f64();
                        g += h[(i, c)].f64() * lin.prior_delta[c].f64();
                    }
                    dec -= d[i].f64() * (g + 0.5 * hd);
                }
            }
        }
        dec
    }

    /// Total cost at the current estimate (summed in landmark order whatever the thread count).
    fn cost(&mut self, order: &Order) -> f64 {
        let w = self.weights();
        self.pairs
            .rebuild(order, &self.frames, self.landmarks.values(), &self.rig);
        let (pairs, rig, landmarks) = (&self.pairs, &self.rig, &self.landmarks);
        let vis: f64 = match &self.pool {
            None => landmarks
                .values()
                .map(|l| landmark_cost(l, order, pairs, rig, &w))
                .sum(),
            Some(pool) => {
                self.lm_ids.clear();
                self.lm_ids.extend(landmarks.keys().copied());
                self.lm_cost.clear();
                self.lm_cost.resize(self.lm_ids.len(), 0.0);
                let (ids, costs) = (&self.lm_ids, &mut self.lm_cost);
                pool.install(|| {
                    costs
                        .par_iter_mut()
                        .zip(ids.par_iter())
                        .for_each(|(c, id)| {
                            *c = landmark_cost(&landmarks[id], order, pairs, rig, &w)
                        })
                });
                self.lm_cost.iter().sum()
            }
        };
        let mut e = vis;
        if !self.vo {
            let noise = self.noise.unwrap();
            let mut prev: Option<&Frame<S>> = None;
            for fj in self.frames.values().filter(|f| f.full) {
                let Some(fi) = prev.replace(fj) else {
                    continue;
                };
                if let Some((pre, l)) = self.preint.get(&fi.state.t_ns) {
                    let r = l * pre.residual(&fi.state, &fj.state, &self.gravity);
                    e += 0.5 * r.iter().map(|v| v.f64() * v.f64()).sum::<f64>();
                    if let Ok(b) = imu::BiasResidual::new(&fi.state, &fj.state, &noise) {
                        e += 0.5 * b.weighted().iter().map(|v| v.f64() * v.f64()).sum::<f64>();
                    }
                }
            }
        }
        if let Some(g) = &self.gauge {
            let (rows, _, r) = g.linearize(&self.frames[&g.t_ns].state.t_w_i);
            e += 0.5 * r[..rows].iter().map(|v| v.f64() * v.f64()).sum::<f64>();
        }
        e + self
            .prior
            .as_ref()
            .unwrap()
            .cost(&self.frames, &mut self.prior_buf)
    }

    fn backup(&mut self) {
        self.frames.values_mut().for_each(Frame::backup);
        self.landmarks.values_mut().for_each(Landmark::backup);
    }

    fn restore(&mut self) {
        self.frames.values_mut().for_each(Frame::restore);
        self.landmarks.values_mut().for_each(Landmark::restore);
    }

    /// Levenberg–Marquardt on the RCS with Basalt's schedule (seed 001 §3.1.4, §5). Its
    /// buffers (linearization, increment, back-substitution) are the engine's, reused.
    fn optimize(&mut self) -> Result<(), FrameError> {
        if self.frames.len() < 2 {
            return Ok(());
        }
        let mut lin = std::mem::take(&mut self.lin);
        let mut dx = std::mem::take(&mut self.dx);
        let out = self.optimize_with(&mut lin, &mut dx);
        self.lin = lin;
        self.dx = dx;
        out
    }

    fn optimize_with(
        &mut self,
        lin: &mut Linearization<S>,
        dx: &mut Vec<S>,
    ) -> Result<(), FrameError> {
        let mut lambda = self.cfg.lm_lambda_initial;
        let mut nu = 2.0;
        let mut relin = true;
        let mut it = 0;
        let mut solves = 0u64;
        let mut rejected = 0u64;
        while it <= self.cfg.max_iterations {
            let mut clock = StageClock::start();
            if relin {
                self.linearize(lin)?;
                clock.reset();
                self.build_rcs(lin)?;
                clock.lap(&mut self.diag, "rcs");
                relin = false;
            }
            let l = &*lin;
            let n = l.order.n;
            dx.clear();
            dx.resize(n, S::zero());
            // up to 3 tries for a finite increment
            let mut ok = false;
            for _ in 0..3 {
                if solve_damped(
                    &self.rcs,
                    S::c(lambda),
                    S::c(self.cfg.lm_lambda_min),
                    &mut self.solve_ws,
                    dx,
                )
                .is_ok()
                {
                    ok = true;
                    break;
                }
                lambda *= nu;
                nu *= 2.0;
            }
            solves += 1;
            clock.lap(&mut self.diag, "solve");
            if !ok {
                self.diag.count("lm_solve_failed", 1);
                break;
            }
            self.backup();
            // back-substitution: landmark increments; the model cost decrease from the RCS
            let nb = self.block_ids.len();
            self.bs.clear();
            self.bs.resize(nb, None);
            {
                let (blocks, ok, dxr) = (&self.blocks[..nb], &self.block_ok, &**dx);
                let bs = |(out, (b, o)): (&mut Option<Vector3<S>>, (&B, &bool))| {
                    *out = if *o {
                        b.landmark_increment(dxr).ok()
                    } else {
                        None
                    };
                };
                match &self.pool {
                    None => self
                        .bs
                        .iter_mut()
                        .zip(blocks.iter().zip(ok.iter()))
                        .for_each(bs),
                    Some(pool) => pool.install(|| {
                        self.bs
                            .par_iter_mut()
                            .zip(blocks.par_iter().zip(ok.par_iter()))
                            .for_each(bs)
                    }),
                }
            }
            let l_diff = l.eliminated_decrease + self.rcs.model_decrease(dx);
            for (i, r) in self.bs.iter().enumerate() {
                if let Some(dl) = r
                    && let Some(lm) = self.landmarks.get_mut(&self.block_ids[i])
                {
                    lm.apply(dl);
                }
            }
            for s in &l.order.slots {
                self.frames
                    .get_mut(&s.t_ns)
                    .unwrap()
                    .apply(&dx[s.offset..s.offset + s.dim]);
            }
            clock.lap(&mut self.diag, "back_substitute");
            let e0 = l.cost;
            let e1 = self.cost(&l.order);
            clock.lap(&mut self.diag, "cost");
            let rho = (e0 - e1) / l_diff;
            let max_inc = dx.iter().fold(0.0f64, |m, v| m.max(v.f64().abs()));
            it += 1;
            if l_diff > 0.0 && rho > 0.0 && e1.is_finite() {
                lambda *= (1.0 / 3.0f64).max(1.0 - (2.0 * rho - 1.0).powi(3));
                lambda = lambda.max(self.cfg.lm_lambda_min);
                nu = 2.0;
                relin = true;
                if (e0 - e1) / e0.max(1e-300) < self.cfg.lm_rel_cost_tol
                    || max_inc < self.cfg.lm_inc_tol
                {
                    break;
                }
            } else {
                rejected += 1;
                self.restore();
                lambda *= nu;
                nu *= 2.0;
                if lambda > self.cfg.lm_lambda_max {
                    break;
                }
            }
        }
        self.diag.count("lm_solves", solves);
        self.diag.count("lm_rejected", rejected);
        Ok(())
    }

    /// Drops observations with large residuals, landmarks behind their host or with too few
    /// observations (Basalt's `filterOutliers`, which its VIO never calls).
    fn remove_outliers(&mut self) {
        let thr = self.cfg.outlier_threshold;
        let min_obs = self.cfg.min_landmark_obs;
        let (frames, rig) = (&self.frames, &self.rig);
        let mut bad_obs = 0u64;
        let mut bad_lm = 0u64;
        let dead = &mut self.dead;
        dead.clear();
        for (id, l) in self.landmarks.iter_mut() {
            if l.lm.inv_dist <= S::zero() || !l.lm.dir.iter().all(|v| v.finite()) {
                dead.push(*id);
                bad_lm += 1;
                continue;
            }
            let fh = &frames[&l.host.0];
            let host = l.host;
            let before = l.obs.len();
            let mut host_bad = false;
            l.obs.retain(|o| {
                let ft = &frames[&o.t_ns];
                let keep = factors::reproject_inv_dist_residual(
                    &l.lm,
                    &fh.state.t_w_i,
                    &ft.state.t_w_i,
                    &rig.t_i_c[host.1],
                    &rig.t_i_c[o.cam],
                    &rig.cams[o.cam],
                    &o.uv,
                )
                .is_some_and(|(r, p_t)| p_t.z > S::zero() && r.norm().f64() <= thr);
                if !keep && o.t_ns == host.0 && o.cam == host.1 {
                    host_bad = true;
                }
                keep
            });
            bad_obs += (before - l.obs.len()) as u64;
            if host_bad || l.obs.len() < min_obs {
                dead.push(*id);
                bad_lm += 1;
            }
        }
        for id in dead.iter() {
            if let Some(l) = self.landmarks.remove(id) {
                self.obs_pool.give(l.obs);
            }
        }
        self.diag.count("outlier_observations", bad_obs);
        self.diag.count("outlier_landmarks", bad_lm);
    }

    fn next_random(&mut self) -> f64 {
        // xorshift64*: a fixed, reproducible random direction per marginalization
        let mut x = self.rng_state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng_state = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }

    /// Marginalizes old states, one keyframe if there are too many, and lost landmarks into the
    /// prior (Basalt's rule, basalt.md §3). Its buffers are the engine's, reused: nothing is
    /// allocated once warm with `--marg sqrt` (the SC baselines build their Hessians anew).
    fn marginalize(&mut self) -> Result<bool, FrameError> {
        let mut mb = self.marg_bufs.take().unwrap_or_default();
        let out = self.marginalize_with(&mut mb);
        self.marg_bufs = Some(mb);
        out
    }

    fn marginalize_with(&mut self, mb: &mut MargBuffers<S, B>) -> Result<bool, FrameError> {
        let MargBuffers {
            full,
            marg_all,
            convert,
            kfs,
            drop_kf,
            cands,
            lm_marg,
            aom,
            cols,
            col_start,
            kept,
            order,
            blocks,
            pfs,
            prior_delta,
            prior_cols,
            stacked,
            cmap,
            re,
            qr_buf,
            qr_cap,
            spare,
            delta,
        } = mb;
        full.clear();
        full.extend(self.frames.iter().filter(|(_, f)| f.full).map(|(t, _)| *t));
        let n_pose = self.frames.len() - full.len();
        if !(full.len() >= self.cfg.max_states || n_pose > self.cfg.max_kfs) {
            return Ok(false);
        }
        let n_old = full.len().saturating_sub(self.cfg.max_states - 1);
        let anchor = full[n_old.min(full.len() - 1)];
        let newest = *self.frames.keys().next_back().unwrap();
        // what happens to each frame of the marginalization problem (frames up to the anchor);
        // the sets are sorted vectors
        marg_all.clear();
        convert.clear();
        for &t in &full[..n_old] {
            if self.frames[&t].is_kf {
                convert.push(t);
            } else {
                marg_all.push(t);
            }
        }
        let has = |v: &[i64], t: i64| v.binary_search(&t).is_ok();
        // keyframes to drop
        kfs.clear();
        kfs.extend(
            self.frames
                .iter()
                .filter(|(t, f)| f.is_kf && !has(marg_all, **t))
                .map(|(t, _)| *t),
        );
        let mut n_kf = kfs.len();
        drop_kf.clear();
        while n_kf > self.cfg.max_kfs {
            cands.clear();
            cands.extend(
                kfs.iter()
                    .copied()
                    .take(kfs.len().saturating_sub(2))
                    .filter(|t| *t < anchor && !has(drop_kf, *t)),
            );
            if cands.is_empty() {
                break;
            }
            let pick = self.pick_keyframe(cands, kfs, drop_kf, newest);
            drop_kf.insert(drop_kf.partition_point(|x| *x < pick), pick);
            n_kf -= 1;
        }
        for &t in drop_kf.iter() {
            if let Ok(i) = convert.binary_search(&t) {
                convert.remove(i);
            }
            if let Err(i) = marg_all.binary_search(&t) {
                marg_all.insert(i, t);
            }
        }
        // landmarks to marginalize: hosted in dropped keyframes, and lost ones
        lm_marg.clear();
        lm_marg.extend(
            self.landmarks
                .iter()
                .filter(|(id, l)| {
                    has(drop_kf, l.host.0)
                        || (self.cfg.marg_lost_landmarks
                            && self.current_ids.binary_search(id).is_err())
                })
                .map(|(id, _)| *id),
        );

        // column map of the marginalization problem: marginalized dims first
        aom.clear();
        aom.extend(
            self.frames
                .iter()
                .filter(|(t, _)| **t <= anchor)
                .map(|(t, f)| (*t, if f.full { self.full_dim } else { POSE_DIM })),
        );
        let is_marg =
            |t: i64, d: usize| -> bool { has(marg_all, t) || (has(convert, t) && d >= POSE_DIM) };
        let mut n_marg = 0;
        for &(t, dim) in aom.iter() {
            n_marg += (0..dim).filter(|&d| is_marg(t, d)).count();
        }
        let (mut cm, mut ck) = (0, n_marg);
        cols.clear();
        col_start.clear();
        kept.clear();
        for &(t, dim) in aom.iter() {
            col_start.push(cols.len());
            let mut kdim = 0;
            for d in 0..dim {
                if is_marg(t, d) {
                    cols.push(cm);
                    cm += 1;
                } else {
                    cols.push(ck);
                    ck += 1;
                    kdim += 1;
                }
            }
            if kdim > 0 {
                kept.push((t, kdim));
            }
        }
        let (aom, cols, col_start) = (&*aom, &*cols, &*col_start);
        let cols_of = |t: i64| -> &[usize] {
            let i = aom.binary_search_by_key(&t, |x| x.0).unwrap();
            &cols[col_start[i]..col_start[i] + aom[i].1]
        };
        let n_all = ck;
        let n_keep = n_all - n_marg;

        let mut clock = StageClock::start();
        // freeze the linearization points of every frame in the problem (FEJ)
        for &(t, _) in aom {
            self.frames.get_mut(&t).unwrap().set_linearized();
        }
        // order restricted to the problem's frames, for the landmark blocks
        order.set(aom.iter().copied());
        let w = self.weights();
        let mut n_blocks = 0;
        let (max_obs, max_poses) = self.max_block_size();
        self.pairs.rebuild(
            order,
            &self.frames,
            lm_marg.iter().map(|id| &self.landmarks[id]),
            &self.rig,
        );
        let sc = self.scratch[0].get_mut().expect("scratch lock");
        for id in lm_marg.iter() {
            let l = &self.landmarks[id];
            if blocks.len() == n_blocks {
                // twice as many as needed so far, so that later steps rarely need more
                let more = blocks.len().max(16);
                blocks.extend((0..more).map(|_| reserved_block(max_obs, max_poses)));
            }
            let b = &mut blocks[n_blocks];
            if fill_block(b, l, order, &self.pairs, &self.rig, &w, sc).is_some() {
                n_blocks += 1;
            }
        }
        let blocks = &blocks[..n_blocks];
        // IMU factors inside the problem
        let mut n_pf = 0;
        if !self.vo {
            let noise = self.noise.unwrap();
            let mut prev: Option<i64> = None;
            for &(tj, _) in aom.iter().filter(|(t, _)| self.frames[t].full) {
                let Some(ti) = prev.replace(tj) else {
                    continue;
                };
                let (pre, l) = &self.preint[&ti];
                let f = next_factor(pfs, &mut n_pf);
                imu_factor_into(
                    f,
                    pre,
                    l,
                    &noise,
                    &self.gravity,
                    &self.frames[&ti],
                    &self.frames[&tj],
                    [(0, FULL_DIM), (0, FULL_DIM)],
                )
                .map_err(|e| FrameError::Fatal(e.to_string()))?;
            }
        }
        let pfs = &pfs[..n_pf];
        let mut prior = self.prior.take().unwrap();
        prior.delta_into(&self.frames, prior_delta);
        prior_cols.clear();
        for &(t, dim) in &prior.frames {
            prior_cols.extend_from_slice(&cols_of(t)[..dim]);
        }
        let lm_rows: usize = blocks.iter().map(|b| b.n_marg_rows()).sum();
        let pf_rows: usize = pfs.iter().map(|f| f.j.nrows()).sum();
        let prior_rows = match &prior.form {
            PriorForm::Sqrt { j, .. } => j.nrows(),
            PriorForm::Hessian { .. } => 0,
        };
        let m = (lm_rows + pf_rows + prior_rows).max(1);
        sqrt::util::resize_zeroed(stacked, m, n_all + 1);
        let mut a = stacked.as_mut();
        let mut row = 0;
        for b in blocks {
            cmap.clear();
            for &o in b.pose_offsets() {
                let s = order.slots.iter().find(|s| s.offset == o).unwrap();
                cmap.push(cols_of(s.t_ns)[0]);
            }
            b.write_marg_rows(a.rb_mut(), row, cmap)
                .map_err(|e| FrameError::Fatal(e.to_string()))?;
            row += b.n_marg_rows();
        }
        for f in pfs {
            let mut c = 0;
            for &(t, _) in &f.frames {
                let cols = cols_of(t);
                for k in 0..FULL_DIM {
                    for i in 0..f.j.nrows() {
                        a[(row + i, cols[k])] = f.j[(i, c + k)];
                    }
                }
                c += FULL_DIM;
            }
            for i in 0..f.j.nrows() {
                a[(row + i, n_all)] = f.r[i];
            }
            row += f.j.nrows();
        }
        if let PriorForm::Sqrt { j, r } = &prior.form {
            re.clear();
            re.extend_from_slice(r);
            sqrt::marg::shift_prior(j.as_ref(), re, prior_delta);
            for i in 0..j.nrows() {
                for (c, &pc) in prior_cols.iter().enumerate() {
                    a[(row + i, pc)] = j[(i, c)];
                }
                a[(row + i, n_all)] = re[i];
            }
        }
        clock.lap(&mut self.diag, "marg_linearize");
        // the new prior over the kept columns (relative to the current estimate)
        match self.cfg.marg {
            MargKind::Sqrt => {
                if qr_cap.0 < m || qr_cap.1 < n_all + 1 {
                    // headroom: the number of rows varies with the landmarks marginalized
                    *qr_cap = (
                        sqrt::util::with_headroom(m).next_multiple_of(32),
                        (n_all + 1).next_multiple_of(16),
                    );
                    *qr_buf = MemBuffer::new(sqrt::marg::flat_qr_marginalize_scratch::<S>(
                        qr_cap.0, qr_cap.1,
                    ));
                }
                sqrt::marg::flat_qr_marginalize_into(
                    a,
                    n_marg,
                    RankThreshold::default_for::<S>(),
                    Par::Seq,
                    MemStack::new(qr_buf),
                    spare,
                );
                // the old prior's buffers become the spare of the next marginalization
                match &mut prior.form {
                    PriorForm::Sqrt { j, r } => {
                        std::mem::swap(j, &mut spare.j);
                        std::mem::swap(r, &mut spare.r);
                    }
                    PriorForm::Hessian { .. } => unreachable!("--marg sqrt keeps a sqrt prior"),
                }
            }
            MargKind::Sc | MargKind::ScLdlt => {
                let mut hb = Mat::<S>::zeros(n_all, n_all + 1);
                {
                    let (h, b) = hb.as_mut().split_at_col_mut(n_all);
                    sqrt::schur::hessian_from_stacked(a.rb(), h, b, Par::Seq);
                }
                if let PriorForm::Hessian { h, b } = &prior.form {
                    let np = prior_cols.len();
                    for i in 0..np {
                        let mut g = b[(i, 0)];
                        for c in 0..np {
                            g += h[(i, c)] * prior_delta[c];
                            hb[(prior_cols[i], prior_cols[c])] += h[(i, c)];
                        }
                        hb[(prior_cols[i], n_all)] += g;
                    }
                }
                let req = sqrt::schur::schur_marginalize_scratch::<S>(n_all, n_marg);
                let mut buf = MemBuffer::new(req);
                let mut out = Mat::<S>::zeros(n_keep, n_keep + 1);
                let rel_tol = S::EPSILON.f64().sqrt();
                sqrt::schur::schur_marginalize(
                    hb.as_ref(),
                    n_marg,
                    rel_tol,
                    out.as_mut(),
                    Par::Seq,
                    MemStack::new(&mut buf),
                );
                let h = out.as_ref().get(.., ..n_keep).to_owned();
                let b = out.as_ref().get(.., n_keep..).to_owned();
                prior.form = if self.cfg.marg == MargKind::Sc {
                    PriorForm::Hessian { h, b }
                } else {
                    let p = sqrt::schur::ldlt_sqrt(h.as_ref(), b.as_ref(), rel_tol);
                    PriorForm::Sqrt { j: p.j, r: p.r }
                };
            }
        }
        clock.lap(&mut self.diag, "marg_qr");
        // re-anchor at the linearization points: r ← r − Jδ (b ← b − Hδ)
        delta.clear();
        for &(t, kdim) in kept.iter() {
            let f = &self.frames[&t];
            delta.extend(f.delta.iter().take(kdim).map(|v| -*v));
        }
        match &mut prior.form {
            PriorForm::Sqrt { j, r } => sqrt::marg::shift_prior(j.as_ref(), r, delta),
            PriorForm::Hessian { h, b } => {
                for c in 0..n_keep {
                    for i in 0..n_keep {
                        b[(i, 0)] += h[(i, c)] * delta[c];
                    }
                }
            }
        }
        // the prior's frames are the kept ones; the old list becomes the next buffer
        std::mem::swap(&mut prior.frames, kept);
        // update the window
        for t in marg_all.iter() {
            self.frames.remove(t);
        }
        for t in convert.iter() {
            self.frames.get_mut(t).unwrap().full = false;
        }
        let first_full = self
            .frames
            .iter()
            .find(|(_, f)| f.full)
            .map(|(t, _)| *t)
            .unwrap();
        self.preint.retain(|t, _| *t >= first_full);
        for id in lm_marg.iter() {
            if let Some(l) = self.landmarks.remove(id) {
                self.obs_pool.give(l.obs);
            }
        }
        let (frames, pool) = (&self.frames, &mut self.obs_pool);
        let min_obs = self.cfg.min_landmark_obs;
        let mut dropped = 0u64;
        self.landmarks.retain_recycle(
            |_, l| {
                l.obs.retain(|o| frames.contains_key(&o.t_ns));
                let keep = frames.contains_key(&l.host.0) && l.obs.len() >= min_obs;
                dropped += u64::from(!keep);
                keep
            },
            |l| pool.give(l.obs),
        );
        self.diag
            .count("landmarks_marginalized", lm_marg.len() as u64);
        self.diag.count("landmarks_dropped_at_marg", dropped);
        for tr in self.tracks.values_mut() {
            tr.retain(|o| frames.contains_key(&o.t_ns));
        }
        if let Some(g) = &mut self.gauge
            && !self.frames.contains_key(&g.t_ns)
        {
            let (&t0, f0) = self.frames.iter().next().unwrap();
            g.t_ns = t0;
            g.pose = f0.state.t_w_i;
        }
        // the prior must be over the leading frames, with their current dims
        debug_assert!(
            prior
                .frames
                .iter()
                .zip(self.frames.iter())
                .all(|(p, (t, f))| {
                    p.0 == *t && p.1 == if f.full { self.full_dim } else { POSE_DIM }
                })
        );
        self.prior = Some(prior);
        clock.lap(&mut self.diag, "marg_update");
        Ok(true)
    }

    fn pick_keyframe(&self, cands: &[i64], kfs: &[i64], dropped: &[i64], newest: i64) -> i64 {
        // 1. the oldest keyframe whose hosted landmarks are mostly not tracked any more
        for &t in cands {
            let (mut hosted, mut tracked) = (0usize, 0usize);
            for (id, l) in self.landmarks.iter() {
                if l.host.0 == t {
                    hosted += 1;
                    tracked += usize::from(self.current_ids.binary_search(id).is_ok());
                }
            }
            if hosted == 0 || (tracked as f64) < self.cfg.kf_marg_feature_ratio * hosted as f64 {
                return t;
            }
        }
        // 2. DSO's distance score: far from the newest frame, close to the other keyframes
        let pos = |t: i64| self.frames[&t].state.t_w_i.t.map(|v| v.f64());
        let p_last = pos(newest);
        let mut best = (f64::NEG_INFINITY, cands[0]);
        for &t in cands {
            let pi = pos(t);
            let mut denom = 0.0;
            for &o in kfs {
                if o != t && !dropped.contains(&o) {
                    denom += 1.0 / ((pi - pos(o)).norm() + 1e-5);
                }
            }
            let score = (pi - p_last).norm().sqrt() * denom;
            if score > best.0 {
                best = (score, t);
            }
        }
        best.1
    }

    /// Seed 001 §5.2: prior cost change along the gauge directions and the smallest eigenvalue
    /// of `H_m`, in f64.
    fn gauge_diagnostics(&mut self, prior: &Prior<S>, t_ns: i64) {
        let dirs = gauge_directions(&prior.frames, &self.frames);
        let n = prior.n();
        let mut rnd: Vec<f64> = (0..n).map(|_| self.next_random()).collect();
        let nr = rnd.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        rnd.iter_mut().for_each(|v| *v /= nr);
        // the smallest eigenvalue of H_m and the numerical health of the prior, λ_min / λ_max
        // of H_m over the run: the square-root form from one SVD of J (on J's row space, which
        // cannot go negative), the Hessian form from H's eigenvalues (negative when f32
        // rounding made it indefinite)
        let ((d, random), min_eig, rel) = match &prior.form {
            PriorForm::Sqrt { j, r } => {
                let f = |d: &[f64]| sqrt::gauge::cost_change_sqrt(j.as_ref(), r, d);
                let de: Vec<f64> = dirs.iter().map(|d| f(d)).collect();
                let (min, rel) = sqrt::gauge::jtj_min_and_relative_eigenvalue(j.as_ref());
                ((de, f(&rnd)), min, rel)
            }
            PriorForm::Hessian { h, b } => {
                let f = |d: &[f64]| sqrt::gauge::cost_change_hessian(h.as_ref(), b.as_ref(), d);
                let de: Vec<f64> = dirs.iter().map(|d| f(d)).collect();
                let (min, rel) = sqrt::gauge::min_and_relative_eigenvalue(h.as_ref());
                if rel < PRIOR_INDEFINITE_REL {
                    self.diag.count("prior_indefinite", 1);
                }
                ((de, f(&rnd)), min, rel)
            }
        };
        self.diag.track_min("prior_rel_min_eig", t_ns, rel);
        self.diag.push_gauge(GaugeEntry {
            t_ns,
            de: GaugeDeltas {
                x: d[0],
                y: d[1],
                z: d[2],
                roll: d[3],
                pitch: d[4],
                yaw: d[5],
                random,
            },
            min_eig,
        });
    }

    /// The window's landmarks in the world frame (host pose · camera extrinsic · point), f64;
    /// those at infinity (inverse distance 0) or with a non-finite bearing are left out.
    pub fn landmarks_world(&self) -> Vec<Vector3<f64>> {
        self.landmarks
            .values()
            .filter(|l| l.lm.inv_dist > S::zero() && l.lm.dir.iter().all(|v| v.finite()))
            .filter_map(|l| {
                let host = self.frames.get(&l.host.0)?;
                let p = host.state.t_w_i * self.rig.t_i_c[l.host.1] * l.lm.point();
                let p = p.map(|v| v.f64());
                p.iter().all(|v| v.is_finite()).then_some(p)
            })
            .collect()
    }

    /// The marginalization prior's `(J, r)` when it is in square-root form (tests).
    pub fn sqrt_prior(&self) -> Option<(&Mat<S>, &[S])> {
        match &self.prior.as_ref()?.form {
            PriorForm::Sqrt { j, r } => Some((j, r)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests;
