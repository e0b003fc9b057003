//! The visual front end: images in, [`FeatureFrame`]s out (the same frames the measurement
//! stream reader yields, so both back ends take them unchanged).
//!
//! Per frame ([`FrontEnd::process`]):
//! 1. an f32 Gaussian pyramid per camera ([1 4 6 4 1]/16, 2× subsampling; 8- or 16-bit input);
//! 2. every track is followed frame to frame in its camera by SE(2) inverse-compositional
//!    alignment of a mean-normalized patch, coarse to fine (rotation on the finest
//!    `rotation_levels` levels, translation above), starting at the constant-velocity prediction
//!    (`predict_motion`; the old position if that fails), on the whole pyramid (or from the
//!    coarsest level the track's last prediction error needs, `adaptive_levels`), and kept only
//!    if tracking back from the result returns within `sqrt(max_recovered_dist2)` px ([`patch`]);
//! 3. cam0 tracks lost → the track ends in every camera; observations in the other cameras are
//!    dropped when they fail the epipolar check `|f0ᵀ E fc| ≤ epipolar_error` on unit bearings
//!    (`E = [t̂]× R` of `T_c0_c = T_i_c0⁻¹ T_i_c`, t̂ the unit baseline; any camera model, through
//!    `Camera::unproject`);
//! 4. grid cells of cam0 without a track get the best FAST-9 corner of the cell, with the
//!    threshold halved from `fast_threshold` down to `fast_min_threshold` until one is found;
//! 5. new points are matched into every other camera (patch tracking from cam0, starting at the
//!    infinite-depth prediction plus the median offset of the current stereo tracks, then at the
//!    prediction at `stereo_depth_guess_m`), with the forward-backward and epipolar checks.
//!
//! Track ids are unique over the run; the same id in two cameras is the same landmark. Pixel
//! coordinates are distorted (raw image) coordinates, (0, 0) the centre of the top-left pixel.
//! Point-wise work runs in parallel with rayon (`parallel`), with results independent of the
//! thread schedule. Once warm, a frame allocates nothing but the returned [`FeatureFrame`]
//! ([`FrontEnd::process_into`] reuses one).

pub mod fast;
pub mod image;
pub mod patch;

#[cfg(test)]
mod tests;

use calib::Rig;
use camera::Camera;
use measurement::{FeatureFrame, FeatureObs, GrayImage, ImageFrame, Pixels};
use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

pub use fast::Fast;
pub use image::{ImageF32, Pyramid, Sample};
pub use patch::{Layout, Pattern, TrackParams, prefetch_patch, track, track_fb, track_fb_layout};

/// Front-end parameters (JSON/YAML via serde; every field has a default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontEndConfig {
    /// Patch pattern.
    pub pattern: Pattern,
    /// Coarsest pyramid level used for tracking (levels 0..=levels).
    pub levels: usize,
    /// Gauss–Newton iterations per level.
    pub max_iterations: usize,
    /// A level stops iterating once the step is below this, px (0 = always `max_iterations`).
    pub convergence_eps: f32,
    /// Rotation is estimated on the finest `rotation_levels` levels, translation only above
    /// (0 = translation only, the default: on the rendered EuRoC-like bench, translation-only
    /// tracks last 10.4 frames against 6.8 with rotation on level 0, at the same time per frame,
    /// with median errors 0.15 and 0.13 px; OpenVINS's KLT is translation-only too).
    pub rotation_levels: usize,
    /// Forward-backward check: maximum squared round-trip error, px².
    pub max_recovered_dist2: f32,
    /// Detection grid cell size, px.
    pub grid_size: usize,
    /// Corners keep this distance from the image border, px.
    pub detection_border: usize,
    /// First FAST threshold (grey levels of an 8-bit image).
    pub fast_threshold: f32,
    /// The threshold is halved down to this value while a cell has no corner.
    pub fast_min_threshold: f32,
    /// Maximum `|f0ᵀ E fc|` (unit bearings, unit baseline: ≈ the angle in rad off the epipolar
    /// plane).
    pub epipolar_error: f64,
    /// Match new cam0 points into the other cameras.
    pub stereo: bool,
    /// Stereo matching of a new point starts at the median offset of the current stereo
    /// tracks from the infinite-depth prediction and, if that fails (or before any stereo
    /// track), at the point's prediction at this depth (m; `None` = infinitely far).
    pub stereo_depth_guess_m: Option<f64>,
    /// When those fail, the match is searched along the epipolar curve: starts from infinite
    /// depth down to this depth (m), `stereo_search_step_px` apart (wide baselines such as
    /// KITTI's 0.54 m give disparities beyond the tracker's capture range).
    pub stereo_min_depth_m: f64,
    /// Spacing of the epipolar search's starting points, px (0 disables the search).
    pub stereo_search_step_px: f32,
    /// 16-bit intensities are multiplied by this to reach the 8-bit scale of the FAST
    /// thresholds (1/256 for full-range 16-bit; 1/4 for 10-bit data, …).
    pub u16_scale: f32,
    /// Start frame-to-frame tracking at the constant-velocity prediction (the track's last
    /// displacement, or the camera's median one), falling back to the old position.
    pub predict_motion: bool,
    /// Start a frame-to-frame track at the coarsest level its last prediction error needs
    /// (`2·error + 1` px at one px per level), falling back to the whole pyramid if it fails.
    /// Off by default: the bench tracks ~15 % faster with it, and more and longer tracks, but
    /// their p95 error grows 0.79 → 0.84 px, and the filter feels it on the rendered EuRoC-like
    /// sequences (ATE 0.0030–0.0062 → 0.0067–0.0096 m; the smoother's stays 0.0011–0.0067 m).
    pub adaptive_levels: bool,
    /// Run point-wise work on rayon's pool.
    pub parallel: bool,
}

impl Default for FrontEndConfig {
    fn default() -> Self {
        Self {
            pattern: Pattern::Pattern51,
            levels: 3,
            max_iterations: 5,
            convergence_eps: 0.01,
            rotation_levels: 0,
            max_recovered_dist2: 0.04,
            grid_size: 50,
            detection_border: 19,
            fast_threshold: 40.0,
            fast_min_threshold: 5.0,
            epipolar_error: 0.005,
            stereo: true,
            stereo_depth_guess_m: Some(2.0),
            stereo_min_depth_m: 1.0,
            stereo_search_step_px: 20.0,
            u16_scale: 1.0 / 256.0,
            predict_motion: true,
            adaptive_levels: false,
            parallel: true,
        }
    }
}

/// Front-end failures: bad configuration or input that does not match the calibration.
#[derive(Debug, thiserror::Error)]
pub enum FrontEndError {
    /// A configuration value or the rig is unusable.
    #[error("front end: {0}")]
    Config(String),
    /// The frame's image count differs from the rig's camera count.
    #[error("frame at t = {t_ns} ns has {got} images, the calibration has {expected} cameras")]
    ImageCount {
        t_ns: i64,
        got: usize,
        expected: usize,
    },
    /// An image's size differs from its camera's calibration.
    #[error(
        "frame at t = {t_ns} ns, camera {camera}: image is {width}×{height} px, the calibration says {expected_width}×{expected_height}"
    )]
    ImageSize {
        t_ns: i64,
        camera: String,
        width: u32,
        height: u32,
        expected_width: u32,
        expected_height: u32,
    },
    /// The pixel buffer does not hold width × height values.
    #[error(
        "frame at t = {t_ns} ns, camera {camera}: pixel buffer has {got} values, {width}×{height} needs {need}"
    )]
    PixelCount {
        t_ns: i64,
        camera: String,
        width: u32,
        height: u32,
        got: usize,
        need: usize,
    },
}

/// Counts of the last processed frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// cam0 tracks continued from the previous frame.
    pub tracked: usize,
    /// cam0 tracks lost (tracking or forward-backward failure).
    pub lost: usize,
    /// New cam0 points.
    pub detected: usize,
    /// Observations in other cameras continued frame to frame.
    pub secondary_tracked: usize,
    /// Observations in other cameras lost (tracking, forward-backward, cam0 lost).
    pub secondary_lost: usize,
    /// New points matched into another camera.
    pub stereo_matched: usize,
    /// Observations in other cameras rejected by the epipolar check.
    pub epipolar_rejected: usize,
    /// Tracks alive after the frame (cam0).
    pub alive: usize,
    /// Wall time of the stages, µs: pyramids, frame-to-frame tracking (with the epipolar
    /// check), detection, stereo matching of new points.
    pub time_us: [u32; 4],
}

/// One point-wise tracking job.
#[derive(Clone, Copy, Debug)]
struct Job {
    /// Camera the point is tracked in (into).
    cam: u32,
    /// Track index (or new-point index).
    idx: u32,
    p_old: [f32; 2],
    guess: [f32; 2],
    /// A second starting point, tried if the first fails.
    alt: Option<[f32; 2]>,
    /// Further starting points (stereo matching): `search[a..b]` of the front end.
    search: (u32, u32),
    out: Option<[f32; 2]>,
}

/// Per secondary camera geometry.
#[derive(Clone, Debug)]
struct Secondary {
    /// E = [t̂]× R with (R, t) = T_c0_c (None without baseline).
    e: Option<Matrix3<f64>>,
    /// R_c_c0 and t_c_c0, for predictions.
    r_c_c0: Matrix3<f64>,
    t_c_c0: Vector3<f64>,
    /// Median pixel offset of stereo tracks from the prediction (None before any).
    offset: Option<[f32; 2]>,
}

/// A grid cell to search (index) and its best corner (x, y, score).
type CellJob = (u32, Option<(usize, usize, f32)>);

const ABSENT: [f32; 2] = [f32::NAN, f32::NAN];

/// The front end. See the crate documentation.
#[derive(Debug)]
pub struct FrontEnd {
    cfg: FrontEndConfig,
    layout: Layout,
    params: TrackParams,
    thresholds: Vec<f32>,
    cams: Vec<Camera<f64>>,
    labels: Vec<String>,
    sizes: Vec<(u32, u32)>,
    sec: Vec<Secondary>,
    fast: Fast,
    prev: Vec<Pyramid>,
    cur: Vec<Pyramid>,
    has_prev: bool,
    next_id: u64,
    /// Track ids, and positions `pos[k * n_cams + c]` (NaN = not seen in camera c).
    ids: Vec<u64>,
    pos: Vec<[f32; 2]>,
    /// Last image displacement per observation (NaN = unknown), same layout as `pos`.
    vel: Vec<[f32; 2]>,
    /// How far the last frame-to-frame track ended from its guess, px (NaN = unknown), same
    /// layout as `pos`.
    corr: Vec<f32>,
    /// Median displacement of the last frame's tracks per camera.
    med_vel: Vec<Option<[f32; 2]>>,
    jobs: Vec<Job>,
    /// Epipolar-search starting points of the stereo jobs.
    search: Vec<[f32; 2]>,
    cells: Vec<bool>,
    cell_jobs: Vec<CellJob>,
    new_pts: Vec<[f32; 2]>,
    scratch: Vec<[f32; 2]>,
    med: Vec<f32>,
    stats: FrameStats,
}

fn check_config(cfg: &FrontEndConfig) -> Result<(), FrontEndError> {
    let bad = |m: String| Err(FrontEndError::Config(m));
    if cfg.levels > 12 {
        return bad(format!("levels = {} (at most 12)", cfg.levels));
    }
    if cfg.max_iterations == 0 || cfg.max_iterations > 1000 {
        return bad(format!(
            "max_iterations = {} (1..=1000)",
            cfg.max_iterations
        ));
    }
    let ok = cfg.convergence_eps >= 0.0 && cfg.convergence_eps.is_finite();
    if !ok {
        return bad(format!("convergence_eps = {} (≥ 0)", cfg.convergence_eps));
    }
    let ok = cfg.max_recovered_dist2 > 0.0 && cfg.max_recovered_dist2.is_finite();
    if !ok {
        return bad(format!(
            "max_recovered_dist2 = {} (> 0)",
            cfg.max_recovered_dist2
        ));
    }
    if cfg.grid_size < 4 {
        return bad(format!("grid_size = {} (≥ 4)", cfg.grid_size));
    }
    let ok = cfg.fast_threshold > 0.0
        && cfg.fast_min_threshold > 0.0
        && cfg.fast_min_threshold <= cfg.fast_threshold
        && cfg.fast_threshold.is_finite();
    if !ok {
        return bad(format!(
            "fast_threshold = {}, fast_min_threshold = {} (0 < min ≤ first)",
            cfg.fast_threshold, cfg.fast_min_threshold
        ));
    }
    let ok = cfg.epipolar_error > 0.0 && cfg.epipolar_error.is_finite();
    if !ok {
        return bad(format!("epipolar_error = {} (> 0)", cfg.epipolar_error));
    }
    let ok = cfg.stereo_min_depth_m > 0.0 && cfg.stereo_min_depth_m.is_finite();
    if !ok {
        return bad(format!(
            "stereo_min_depth_m = {} (> 0)",
            cfg.stereo_min_depth_m
        ));
    }
    let ok = cfg.stereo_search_step_px >= 0.0 && cfg.stereo_search_step_px.is_finite();
    if !ok {
        return bad(format!(
            "stereo_search_step_px = {} (≥ 0)",
            cfg.stereo_search_step_px
        ));
    }
    if let Some(d) = cfg.stereo_depth_guess_m
        && (d.is_nan() || d <= 0.0 || d.is_infinite())
    {
        return bad(format!("stereo_depth_guess_m = {d} (> 0)"));
    }
    let ok = cfg.u16_scale > 0.0 && cfg.u16_scale.is_finite();
    if !ok {
        return bad(format!("u16_scale = {} (> 0)", cfg.u16_scale));
    }
    Ok(())
}

/// Coarsest level a frame-to-frame track starts from, given how far its last track ended from
/// its guess (`corr`, px; NaN: unknown, all `levels`): enough levels to cover `2·corr + 1` px
/// at one level-px per level, as the backward check ([`patch::track_fb`]) does. A point whose
/// image motion was predicted to within 0.5 px starts at level 1, within 1.5 px at level 2.
fn fwd_levels(corr: f32, levels: usize) -> usize {
    if !corr.is_finite() {
        return levels;
    }
    let reach = 2.0 * corr + 1.0;
    let mut top = 0;
    while top < levels && reach >= (1u32 << top) as f32 {
        top += 1;
    }
    top
}

/// Runs `f` on every job, in parallel if asked.
fn run<T: Send, F: Fn(&mut T) + Sync + Send>(parallel: bool, items: &mut [T], f: F) {
    if parallel && items.len() > 8 {
        items.par_iter_mut().with_min_len(4).for_each(f);
    } else {
        items.iter_mut().for_each(f);
    }
}

/// Pyramid levels whose memory a job hints (the coarser ones stay in cache).
const PREFETCH_LEVELS: usize = 1;

/// Jobs ahead whose memory [`run_prefetched`] hints.
const PREFETCH_AHEAD: usize = 2;

/// [`run`], hinting the memory of the job [`PREFETCH_AHEAD`] ahead (`ahead`) before each one
/// runs; in parallel each worker takes contiguous chunks and hints within its own.
fn run_prefetched<T: Send + Sync, A: Fn(&T) + Sync + Send, F: Fn(&mut T) + Sync + Send>(
    parallel: bool,
    items: &mut [T],
    ahead: A,
    f: F,
) {
    let seq = |items: &mut [T]| {
        for i in 0..items.len() {
            if let Some(next) = items.get(i + PREFETCH_AHEAD) {
                ahead(next);
            }
            f(&mut items[i]);
        }
    };
    if parallel && items.len() > 8 {
        items.par_chunks_mut(8).for_each(seq);
    } else {
        seq(items);
    }
}

/// `|f0ᵀ E fc|` of unit bearings (`f0` the cam0 bearing), `None` if `pc` does not unproject.
fn epipolar_residual_f0(
    cam_c: &Camera<f64>,
    e: &Matrix3<f64>,
    f0: &Vector3<f64>,
    pc: [f32; 2],
) -> Option<f64> {
    let fc = cam_c.unproject(&Vector2::new(pc[0] as f64, pc[1] as f64))?;
    Some(f0.dot(&(e * fc)).abs())
}

/// Median (upper) of the values, reordering them; `None` if fewer than 5.
fn median_in_place(v: &mut [f32]) -> Option<f32> {
    if v.len() < 5 {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

#[inline]
fn present(p: &[f32; 2]) -> bool {
    !p[0].is_nan()
}

impl FrontEnd {
    /// A front end for the cameras of `rig` (cam0 detects; the others get stereo matches).
    pub fn new(cfg: FrontEndConfig, rig: &Rig) -> Result<FrontEnd, FrontEndError> {
        check_config(&cfg)?;
        if rig.cameras.is_empty() {
            return Err(FrontEndError::Config(
                "the calibration has no camera".into(),
            ));
        }
        for c in &rig.cameras {
            if c.width < 16 || c.height < 16 {
                return Err(FrontEndError::Config(format!(
                    "camera {}: {}×{} px is too small (at least 16×16)",
                    c.label, c.width, c.height
                )));
            }
        }
        let c0 = &rig.cameras[0];
        let sec = rig.cameras[1..]
            .iter()
            .map(|c| {
                let t_c0_c = c0.t_i_c.inverse() * c.t_i_c;
                let r = t_c0_c.r.matrix();
                let t = t_c0_c.t;
                let e = (t.norm() > 1e-9).then(|| {
                    let u = t / t.norm();
                    let tx = Matrix3::new(0.0, -u.z, u.y, u.z, 0.0, -u.x, -u.y, u.x, 0.0);
                    tx * r
                });
                let t_c_c0 = t_c0_c.inverse();
                Secondary {
                    e,
                    r_c_c0: t_c_c0.r.matrix(),
                    t_c_c0: t_c_c0.t,
                    offset: None,
                }
            })
            .collect();
        let mut thresholds = Vec::new();
        let mut t = cfg.fast_threshold;
        while t >= cfg.fast_min_threshold * 0.999 {
            thresholds.push(t);
            t *= 0.5;
        }
        let n = rig.cameras.len();
        Ok(FrontEnd {
            layout: Layout::new(&cfg.pattern.points()),
            params: TrackParams {
                levels: cfg.levels,
                max_iterations: cfg.max_iterations,
                convergence_eps: cfg.convergence_eps,
                max_recovered_dist2: cfg.max_recovered_dist2,
                rotation_levels: cfg.rotation_levels,
            },
            thresholds,
            cams: rig.cameras.iter().map(|c| c.camera.clone()).collect(),
            labels: rig.cameras.iter().map(|c| c.label.clone()).collect(),
            sizes: rig.cameras.iter().map(|c| (c.width, c.height)).collect(),
            sec,
            fast: Fast::new(c0.width as usize),
            prev: vec![Pyramid::default(); n],
            cur: vec![Pyramid::default(); n],
            has_prev: false,
            next_id: 0,
            ids: Vec::new(),
            pos: Vec::new(),
            vel: Vec::new(),
            corr: Vec::new(),
            med_vel: vec![None; n],
            jobs: Vec::new(),
            search: Vec::new(),
            cells: Vec::new(),
            cell_jobs: Vec::new(),
            new_pts: Vec::new(),
            scratch: Vec::new(),
            med: Vec::new(),
            stats: FrameStats::default(),
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FrontEndConfig {
        &self.cfg
    }

    /// Counts of the last frame.
    pub fn stats(&self) -> FrameStats {
        self.stats
    }

    /// Number of live tracks.
    pub fn n_tracks(&self) -> usize {
        self.ids.len()
    }

    /// The pyramids of the last frame, one per camera.
    pub fn pyramids(&self) -> &[Pyramid] {
        &self.cur
    }

    /// Ends the tracks with these ids (e.g. outliers found by the back end).
    pub fn remove_ids(&mut self, ids: &[u64]) {
        let n = self.cams.len();
        for k in 0..self.ids.len() {
            if ids.contains(&self.ids[k]) {
                self.pos[k * n] = ABSENT;
            }
        }
        self.compact();
    }

    /// Forgets all tracks and the previous frame (ids keep counting up).
    pub fn reset(&mut self) {
        self.ids.clear();
        self.pos.clear();
        self.vel.clear();
        self.corr.clear();
        self.med_vel.iter_mut().for_each(|v| *v = None);
        self.has_prev = false;
        for s in &mut self.sec {
            s.offset = None;
        }
    }

    /// Tracks, detects and matches on one frame; returns its features.
    pub fn process(&mut self, frame: &ImageFrame) -> Result<FeatureFrame, FrontEndError> {
        let mut out = FeatureFrame::default();
        self.process_into(frame, &mut out)?;
        Ok(out)
    }

    fn check_frame(&self, frame: &ImageFrame) -> Result<(), FrontEndError> {
        if frame.images.len() != self.cams.len() {
            return Err(FrontEndError::ImageCount {
                t_ns: frame.t_ns,
                got: frame.images.len(),
                expected: self.cams.len(),
            });
        }
        for (c, img) in frame.images.iter().enumerate() {
            let (w, h) = self.sizes[c];
            if (img.width, img.height) != (w, h) {
                return Err(FrontEndError::ImageSize {
                    t_ns: frame.t_ns,
                    camera: self.labels[c].clone(),
                    width: img.width,
                    height: img.height,
                    expected_width: w,
                    expected_height: h,
                });
            }
            let got = match &img.pixels {
                Pixels::U8(p) => p.len(),
                Pixels::U16(p) => p.len(),
            };
            let need = w as usize * h as usize;
            if got != need {
                return Err(FrontEndError::PixelCount {
                    t_ns: frame.t_ns,
                    camera: self.labels[c].clone(),
                    width: w,
                    height: h,
                    got,
                    need,
                });
            }
        }
        Ok(())
    }

    /// [`FrontEnd::process`] into a reused frame (no allocation once warm).
    pub fn process_into(
        &mut self,
        frame: &ImageFrame,
        out: &mut FeatureFrame,
    ) -> Result<(), FrontEndError> {
        self.check_frame(frame)?;
        self.stats = FrameStats::default();
        std::mem::swap(&mut self.prev, &mut self.cur);
        let t0 = Instant::now();
        self.build_pyramids(&frame.images);
        let t1 = Instant::now();
        if self.has_prev {
            self.track_existing();
            self.epipolar_filter();
        }
        let t2 = Instant::now();
        self.detect();
        let t3 = Instant::now();
        self.match_new();
        let t4 = Instant::now();
        let us = |a: Instant, b: Instant| (b - a).as_micros().min(u32::MAX as u128) as u32;
        self.stats.time_us = [us(t0, t1), us(t1, t2), us(t2, t3), us(t3, t4)];
        self.has_prev = true;
        self.stats.alive = self.ids.len();
        self.write(frame.t_ns, out);
        Ok(())
    }

    fn build_pyramids(&mut self, images: &[GrayImage]) {
        let (levels, scale) = (self.cfg.levels, self.cfg.u16_scale);
        if self.cfg.parallel && images.len() > 1 {
            self.cur
                .par_iter_mut()
                .zip(images.par_iter())
                .for_each(|(p, img)| p.build(img, levels, scale));
        } else {
            for (p, img) in self.cur.iter_mut().zip(images) {
                p.build(img, levels, scale);
            }
        }
    }

    /// Frame-to-frame tracking of every observation in its camera.
    fn track_existing(&mut self) {
        let n = self.cams.len();
        self.jobs.clear();
        let predict = self.cfg.predict_motion;
        for k in 0..self.ids.len() {
            for c in 0..n {
                let p = self.pos[k * n + c];
                if present(&p) {
                    // Constant image velocity: the track's own, else the median of the camera.
                    let v = self.vel[k * n + c];
                    let v = if present(&v) {
                        Some(v)
                    } else {
                        self.med_vel[c]
                    };
                    let (guess, alt) = match v {
                        Some(v) if predict && v[0] * v[0] + v[1] * v[1] > 0.25 => {
                            ([p[0] + v[0], p[1] + v[1]], Some(p))
                        }
                        _ => (p, None),
                    };
                    self.jobs.push(Job {
                        cam: c as u32,
                        idx: k as u32,
                        p_old: p,
                        guess,
                        alt,
                        search: (0, 0),
                        out: None,
                    });
                }
            }
        }
        let (prev, cur, pat, prm) = (&self.prev, &self.cur, &self.layout, &self.params);
        let (corr, adaptive) = (&self.corr, self.cfg.adaptive_levels);
        let ahead = |j: &Job| {
            let c = j.cam as usize;
            prefetch_patch(&prev[c], j.p_old, PREFETCH_LEVELS);
            prefetch_patch(&cur[c], j.guess, PREFETCH_LEVELS);
        };
        run_prefetched(self.cfg.parallel, &mut self.jobs, ahead, |j| {
            let c = j.cam as usize;
            // the levels the last prediction error needs, then all of them if that fails
            let top = if adaptive {
                fwd_levels(corr[j.idx as usize * n + c], prm.levels)
            } else {
                prm.levels
            };
            if top < prm.levels {
                let pt = TrackParams {
                    levels: top,
                    ..*prm
                };
                j.out = track_fb_layout(&prev[c], &cur[c], j.p_old, j.guess, pat, &pt);
            }
            if j.out.is_none() {
                j.out = track_fb_layout(&prev[c], &cur[c], j.p_old, j.guess, pat, prm);
            }
            if j.out.is_none()
                && let Some(alt) = j.alt
            {
                j.out = track_fb_layout(&prev[c], &cur[c], j.p_old, alt, pat, prm);
            }
        });
        for c in 0..n {
            // Median velocity per camera for tracks without a history.
            self.med.clear();
            self.med.extend(
                self.jobs
                    .iter()
                    .filter(|j| j.cam as usize == c)
                    .filter_map(|j| j.out.map(|o| o[0] - j.p_old[0])),
            );
            let vx = median_in_place(&mut self.med);
            self.med.clear();
            self.med.extend(
                self.jobs
                    .iter()
                    .filter(|j| j.cam as usize == c)
                    .filter_map(|j| j.out.map(|o| o[1] - j.p_old[1])),
            );
            let vy = median_in_place(&mut self.med);
            self.med_vel[c] = vx.zip(vy).map(|(x, y)| [x, y]);
        }
        for j in &self.jobs {
            let i = j.idx as usize * n + j.cam as usize;
            let ok = j.out.is_some();
            self.pos[i] = j.out.unwrap_or(ABSENT);
            self.vel[i] = j
                .out
                .map_or(ABSENT, |o| [o[0] - j.p_old[0], o[1] - j.p_old[1]]);
            self.corr[i] = j.out.map_or(f32::NAN, |o| {
                ((o[0] - j.guess[0]).powi(2) + (o[1] - j.guess[1]).powi(2)).sqrt()
            });
            match (j.cam, ok) {
                (0, true) => self.stats.tracked += 1,
                (0, false) => self.stats.lost += 1,
                (_, true) => self.stats.secondary_tracked += 1,
                (_, false) => self.stats.secondary_lost += 1,
            }
        }
        // Observations in other cameras of lost cam0 tracks go with them.
        for k in 0..self.ids.len() {
            if !present(&self.pos[k * n]) {
                for c in 1..n {
                    if present(&self.pos[k * n + c]) {
                        self.stats.secondary_lost += 1;
                        self.stats.secondary_tracked -= 1;
                    }
                }
            }
        }
        self.compact();
    }

    /// Drops tracks whose cam0 observation is absent.
    fn compact(&mut self) {
        let n = self.cams.len();
        let mut w = 0;
        for k in 0..self.ids.len() {
            if present(&self.pos[k * n]) {
                self.ids[w] = self.ids[k];
                for c in 0..n {
                    self.pos[w * n + c] = self.pos[k * n + c];
                    self.vel[w * n + c] = self.vel[k * n + c];
                    self.corr[w * n + c] = self.corr[k * n + c];
                }
                w += 1;
            }
        }
        self.ids.truncate(w);
        self.pos.truncate(w * n);
        self.vel.truncate(w * n);
        self.corr.truncate(w * n);
    }

    /// The bearing of a cam0 pixel.
    fn unproject0(&self, p0: [f32; 2]) -> Option<Vector3<f64>> {
        self.cams[0].unproject(&Vector2::new(p0[0] as f64, p0[1] as f64))
    }

    /// Epipolar check of the continued observations in other cameras, and the median offset
    /// of the stereo tracks from the infinite-depth prediction.
    fn epipolar_filter(&mut self) {
        let n = self.cams.len();
        for c in 1..n {
            self.scratch.clear();
            for k in 0..self.ids.len() {
                let (p0, pc) = (self.pos[k * n], self.pos[k * n + c]);
                if !present(&pc) {
                    continue;
                }
                // one unprojection of p0 for the check and the prediction
                let f0 = self.unproject0(p0);
                let keep = match &self.sec[c - 1].e {
                    None => true,
                    Some(e) => f0
                        .and_then(|f0| epipolar_residual_f0(&self.cams[c], e, &f0, pc))
                        .is_some_and(|r| r <= self.cfg.epipolar_error),
                };
                if keep {
                    if let Some(pred) = f0.and_then(|f0| self.predict_f0(c, &f0, None)) {
                        self.scratch.push([pc[0] - pred[0], pc[1] - pred[1]]);
                    }
                } else {
                    self.pos[k * n + c] = ABSENT;
                    self.corr[k * n + c] = f32::NAN;
                    self.stats.epipolar_rejected += 1;
                    self.stats.secondary_tracked -= 1;
                }
            }
            if self.scratch.len() >= 5 {
                let mut m = [0.0f32; 2];
                for (a, mv) in m.iter_mut().enumerate() {
                    self.med.clear();
                    self.med.extend(self.scratch.iter().map(|d| d[a]));
                    let mid = self.med.len() / 2;
                    let (_, v, _) = self.med.select_nth_unstable_by(mid, f32::total_cmp);
                    *mv = *v;
                }
                self.sec[c - 1].offset = Some(m);
            }
        }
    }

    /// Pixel in camera `c` of the cam0 bearing `f0` at `depth` along its ray (None = infinity).
    fn predict_f0(&self, c: usize, f0: &Vector3<f64>, depth: Option<f64>) -> Option<[f32; 2]> {
        let s = &self.sec[c - 1];
        let f0 = *f0;
        let pc = match depth {
            None => s.r_c_c0 * f0,
            Some(d) => s.r_c_c0 * (f0 * d) + s.t_c_c0,
        };
        let uv = self.cams[c].project(&pc)?;
        Some([uv.x as f32, uv.y as f32])
    }

    /// Starting points along the epipolar curve of the cam0 bearing `f0` in camera `c`, from
    /// infinite depth to `stereo_min_depth_m`, about `stereo_search_step_px` apart (uniform in
    /// inverse depth), skipping those within half a step of `tried`; appended to `self.search`.
    fn epipolar_search(&mut self, c: usize, f0: &Vector3<f64>, tried: [Option<[f32; 2]>; 2]) {
        let step = self.cfg.stereo_search_step_px;
        if step <= 0.0 {
            return;
        }
        let rho_max = 1.0 / self.cfg.stereo_min_depth_m;
        let (Some(a), Some(b)) = (
            self.predict_f0(c, f0, None),
            self.predict_f0(c, f0, Some(self.cfg.stereo_min_depth_m)),
        ) else {
            return;
        };
        let span = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let k = ((span / step).ceil() as usize).clamp(1, 32);
        for i in 0..=k {
            let rho = rho_max * i as f64 / k as f64;
            let g = if i == 0 {
                Some(a)
            } else {
                self.predict_f0(c, f0, Some(1.0 / rho))
            };
            let Some(g) = g else { continue };
            let near = |t: &Option<[f32; 2]>| {
                t.is_some_and(|t| {
                    (t[0] - g[0]).powi(2) + (t[1] - g[1]).powi(2) < 0.25 * step * step
                })
            };
            if !tried.iter().any(near) {
                self.search.push(g);
            }
        }
    }

    /// FAST corners in the grid cells without a cam0 track become new tracks.
    fn detect(&mut self) {
        let n = self.cams.len();
        let img0 = &self.cur[0].levels[0];
        let (w, h) = (img0.width, img0.height);
        let g = self.cfg.grid_size;
        let (gx, gy) = (w.div_ceil(g), h.div_ceil(g));
        // Centre the grid: cells start at x0 − g ... so that the margins are equal.
        let ox = (gx * g - w) / 2;
        let oy = (gy * g - h) / 2;
        self.cells.clear();
        self.cells.resize(gx * gy, false);
        for k in 0..self.ids.len() {
            let p = self.pos[k * n];
            let cx = ((p[0] + 0.5).max(0.0) as usize + ox) / g;
            let cy = ((p[1] + 0.5).max(0.0) as usize + oy) / g;
            if cx < gx && cy < gy {
                self.cells[cy * gx + cx] = true;
            }
        }
        self.cell_jobs.clear();
        for (i, &occ) in self.cells.iter().enumerate() {
            if !occ {
                self.cell_jobs.push((i as u32, None));
            }
        }
        let b = self.cfg.detection_border;
        let (fast, thr) = (&self.fast, &self.thresholds);
        run(self.cfg.parallel, &mut self.cell_jobs, |(i, res)| {
            let (cx, cy) = (*i as usize % gx, *i as usize / gx);
            let x0 = (cx * g).saturating_sub(ox).max(b);
            let y0 = (cy * g).saturating_sub(oy).max(b);
            let x1 = ((cx + 1) * g).saturating_sub(ox).min(w.saturating_sub(b));
            let y1 = ((cy + 1) * g).saturating_sub(oy).min(h.saturating_sub(b));
            *res = fast.best_in_cell(img0, (x0, y0, x1, y1), thr);
        });
        self.new_pts.clear();
        for (_, r) in &self.cell_jobs {
            if let Some((x, y, _)) = r {
                self.new_pts.push([*x as f32, *y as f32]);
            }
        }
        self.stats.detected = self.new_pts.len();
        for p in &self.new_pts {
            self.ids.push(self.next_id);
            self.next_id += 1;
            self.pos.push(*p);
            for _ in 1..n {
                self.pos.push(ABSENT);
            }
            for _ in 0..n {
                self.vel.push(ABSENT);
                self.corr.push(f32::NAN);
            }
        }
    }

    /// Stereo matches of the new points (the last `new_pts.len()` tracks).
    fn match_new(&mut self) {
        let n = self.cams.len();
        if n == 1 || !self.cfg.stereo || self.new_pts.is_empty() {
            return;
        }
        let first_new = self.ids.len() - self.new_pts.len();
        // Stereo matching of the new points: first from the median offset of the stereo tracks
        // (if any), then from the depth guess.
        self.jobs.clear();
        self.search.clear();
        for c in 1..n {
            let off = self.sec[c - 1].offset;
            for i in 0..self.new_pts.len() {
                let p = self.new_pts[i];
                let Some(f0) = self.unproject0(p) else {
                    continue;
                };
                let by_depth = self.predict_f0(c, &f0, self.cfg.stereo_depth_guess_m);
                let by_offset = off.and_then(|o| {
                    self.predict_f0(c, &f0, None)
                        .map(|g| [g[0] + o[0], g[1] + o[1]])
                });
                let a = self.search.len() as u32;
                self.epipolar_search(c, &f0, [by_offset, by_depth]);
                let search = (a, self.search.len() as u32);
                let (guess, alt) = match (by_offset, by_depth) {
                    (Some(a), b) => (a, b),
                    (None, Some(b)) => (b, None),
                    (None, None) => continue,
                };
                self.jobs.push(Job {
                    cam: c as u32,
                    idx: i as u32,
                    p_old: p,
                    guess,
                    alt,
                    search,
                    out: None,
                });
            }
        }
        let (cur, pat, prm, search) = (&self.cur, &self.layout, &self.params, &self.search);
        let (cams, sec, max_e) = (&self.cams, &self.sec, self.cfg.epipolar_error);
        let rejected = std::sync::atomic::AtomicUsize::new(0);
        run(self.cfg.parallel, &mut self.jobs, |j| {
            let c = j.cam as usize;
            let p0 = j.p_old;
            let f0 = cams[0].unproject(&Vector2::new(p0[0] as f64, p0[1] as f64));
            let accept = |pc: [f32; 2]| match &sec[c - 1].e {
                None => true,
                Some(e) => {
                    let ok = f0
                        .and_then(|f0| epipolar_residual_f0(&cams[c], e, &f0, pc))
                        .is_some_and(|r| r <= max_e);
                    if !ok {
                        rejected.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                    ok
                }
            };
            j.out = track_fb_layout(&cur[0], &cur[c], j.p_old, j.guess, pat, prm)
                .filter(|&pc| accept(pc));
            if j.out.is_none()
                && let Some(alt) = j.alt
            {
                j.out = track_fb_layout(&cur[0], &cur[c], j.p_old, alt, pat, prm)
                    .filter(|&pc| accept(pc));
            }
            for &g in &search[j.search.0 as usize..j.search.1 as usize] {
                if j.out.is_some() {
                    break;
                }
                j.out = track_fb_layout(&cur[0], &cur[c], j.p_old, g, pat, prm)
                    .filter(|&pc| accept(pc));
            }
        });
        self.stats.epipolar_rejected += rejected.into_inner();
        for j in &self.jobs {
            if let Some(pc) = j.out {
                self.pos[(first_new + j.idx as usize) * n + j.cam as usize] = pc;
                self.stats.stereo_matched += 1;
            }
        }
    }

    fn write(&self, t_ns: i64, out: &mut FeatureFrame) {
        let n = self.cams.len();
        out.t_ns = t_ns;
        out.cams.resize_with(n, Vec::new);
        for (c, obs) in out.cams.iter_mut().enumerate() {
            obs.clear();
            for (k, &id) in self.ids.iter().enumerate() {
                let p = self.pos[k * n + c];
                if present(&p) {
                    obs.push(FeatureObs {
                        id,
                        uv: [p[0] as f64, p[1] as f64],
                    });
                }
            }
        }
    }
}
