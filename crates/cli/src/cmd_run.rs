//! `rootvio run`: odometry on a dataset.
//!
//! The effective configuration is the defaults, then the `--config` file, then the flags;
//! `--print-config` prints it as TOML (which `--config` reads back) and exits. The precision is
//! matched once and the generic [`run`] does the rest: open the dataset, build the back end,
//! run the pipeline ([`backend::run_pipeline`]), write the trajectory and the report.

use crate::CliError;
use crate::mcap_out::{self, McapOut};
use crate::run_config::{BackendKind, InitKind, RunConfig, StereoOffsetMode};
use backend::{
    Backend, FrontStage, GroundTruth, InitMode, Initializer, PipelineMode, PipelineOptions,
    Progress, RunInfo, RunReport, run_pipeline_with_front,
};
use clap::{Args, ValueEnum};
use datasets::{Dataset, DatasetInfo, Format as DataFormat, OpenOptions};
use eval::AlignMode;
use geometry::Precision;
use serde::de::DeserializeOwned;
use smoother::{MargKind, OptKind, Smoother};
use sqrt::SqrtScalar;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use trajectory::{NavStateRecord, Trajectory};

/// Parses a value of a serde enum from its serialized name (`ns`, `sc-ldlt`, …).
fn serde_enum<T: DeserializeOwned>(s: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).map_err(|e| e.to_string())
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Dataset folder or file; without it, a short built-in sequence is simulated.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Dataset format (auto: detected from the layout).
    #[arg(long, value_parser = crate::auto_or::<DataFormat>, default_value = "auto",
          value_name = "auto|euroc|kitti|mcap|stream")]
    pub format: ::std::option::Option<DataFormat>,
    /// Back end [default: smoother].
    #[arg(long, value_enum)]
    pub backend: Option<BackendKind>,
    /// Floating-point precision of the whole pipeline: f32 or f64 [default: f64].
    #[arg(long, value_name = "f32|f64")]
    pub precision: Option<Precision>,
    /// Visual odometry only (no IMU).
    #[arg(long)]
    pub vo: bool,
    /// Calibration file overriding the dataset's own (Kalibr camchain YAML, with
    /// kalibr_imu_chain.yaml beside it when present, or Basalt JSON).
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Configuration file (TOML: sections [run] and [smoother]; see --print-config).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the effective configuration (defaults + --config + flags) as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Smoother: landmark elimination, ns (nullspace QR) or sc (Schur complement).
    #[arg(long, value_parser = serde_enum::<OptKind>, value_name = "ns|sc")]
    pub opt: Option<OptKind>,
    /// Smoother: marginalization, sqrt (flat QR), sc (Schur) or sc-ldlt.
    #[arg(long, value_parser = serde_enum::<MargKind>, value_name = "sqrt|sc|sc-ldlt")]
    pub marg: Option<MargKind>,
    /// Filter: update form, pqr (SRF, permuted QR), llt (SRF, Cholesky; the default), ekf or
    /// srif (square-root information filter; baselines).
    #[arg(long, value_parser = serde_enum::<filter::UpdateKind>, value_name = "pqr|llt|ekf|srif")]
    pub update: Option<filter::UpdateKind>,
    /// Worker threads of the back end.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Stereo VO on a rectified pinhole pair (KITTI): estimate the second camera's disparity
    /// offset over the first frames and correct its principal point (auto), or not (off)
    /// [default: auto].
    #[arg(long, value_enum)]
    pub stereo_offset: Option<StereoOffsetMode>,
    /// Initialization: auto, gt (from the ground truth at the first frame) or data (IMU at
    /// rest; VO: identity) [default: auto].
    #[arg(long, value_enum)]
    pub init: Option<InitKind>,
    /// Alignment for the report's ATE: none, se3 or posyaw [default: se3].
    #[arg(long, value_name = "none|se3|posyaw")]
    pub align: Option<AlignMode>,
    /// Write the per-frame (online) estimates as a trajectory (see --out-traj-format).
    #[arg(long, value_name = "FILE")]
    pub out_traj: Option<PathBuf>,
    /// Format of --out-traj: tum (8 columns) or openvins (20 columns with the orientation and
    /// position covariances, when the back end has them; `rootvio eval` reads both).
    #[arg(long, value_enum, default_value = "tum", value_name = "tum|openvins")]
    pub out_traj_format: OutTrajFormat,
    /// Write OpenVINS's pose covariance file (`t` + upper triangle of the 6×6 `[θ, p]`
    /// covariance per estimate), as `rootvio eval --est-cov` reads it.
    #[arg(long, value_name = "FILE")]
    pub out_cov: Option<PathBuf>,
    /// Write the JSON run report.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write plots (PNG and SVG) into this folder: trajectory and errors against ground truth,
    /// and the smoother's gauge diagnostics.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Write the run as a Foxglove recording (MCAP): estimated poses and trajectory, ground
    /// truth, landmarks, and the camera images with the tracked features drawn over them.
    #[arg(long, value_name = "FILE")]
    pub mcap_out: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// Defaults, then the `--config` file, then the flags.
pub fn effective_config(a: &RunArgs) -> Result<RunConfig, CliError> {
    let mut c = match &a.config {
        Some(p) => RunConfig::load(p)?,
        None => RunConfig::default(),
    };
    if let Some(b) = a.backend {
        c.run.backend = b;
    }
    if let Some(p) = a.precision {
        c.run.precision = p;
    }
    if a.vo {
        c.run.vo = true;
    }
    if let Some(i) = a.init {
        c.run.init = i;
    }
    if let Some(m) = a.stereo_offset {
        c.run.stereo_offset = m;
    }
    if let Some(al) = a.align {
        c.run.align = al;
    }
    if let Some(o) = a.opt {
        c.smoother.opt = o;
    }
    if let Some(m) = a.marg {
        c.smoother.marg = m;
    }
    if let Some(u) = a.update {
        c.filter.update = u;
    }
    if let Some(t) = a.threads {
        if t == 0 {
            return Err(CliError::Msg("--threads must be at least 1".into()));
        }
        c.smoother.threads = t;
    }
    if c.run.queue == 0 {
        return Err(CliError::Msg("run.queue must be at least 1".into()));
    }
    Ok(c)
}

/// Removes the demo folder when the run ends.
struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn execute(a: RunArgs) -> Result<(), CliError> {
    let cfg = effective_config(&a)?;
    if a.print_config {
        out!("{}", cfg.to_toml());
        return Ok(());
    }
    let _demo;
    let dataset = match a.dataset.clone() {
        Some(d) => d,
        None => {
            // the built-in sequence: a 20 s stereo + IMU room flight, rendered (EuRoC layout),
            // through the front end like a downloaded dataset
            let dir = std::env::temp_dir().join(format!("rootvio-demo-{}", std::process::id()));
            let t0 = std::time::Instant::now();
            let mut sc = sim::SimConfig::new(sim::OutputFormat::Euroc);
            sc.duration_s = Some(20.0);
            if !a.quiet {
                eprintln!(
                    "no --dataset: rendering a 20 s stereo + IMU room flight (EuRoC layout, 752×480) in {}",
                    dir.display()
                );
            }
            _demo = TempDir(dir.clone());
            let bar = crate::progress::Bar::new(0, "rendering", "images", !a.quiet);
            let progress = |done: usize, total: usize| {
                // the callback comes from the render threads
                bar.set_total(total as u64);
                bar.set(done as u64);
            };
            let r = sim::simulate(&sc, &dir, &progress).map_err(CliError::msg)?;
            bar.finish();
            if !a.quiet {
                eprintln!(
                    "rendered {} images ({:.0} MB) in {:.1} s",
                    r.images,
                    r.bytes as f64 * 1e-6,
                    t0.elapsed().as_secs_f64()
                );
            }
            dir
        }
    };
    match cfg.run.precision {
        Precision::F32 => run::<f32>(&a, &dataset, &cfg),
        Precision::F64 => run::<f64>(&a, &dataset, &cfg),
    }
}

/// Loads `--calib`: Basalt JSON (by extension or content, see [`calib::load_any`]), otherwise
/// a Kalibr camchain (with the `kalibr_imu_chain.yaml` beside it when present).
pub fn load_calib(path: &Path) -> Result<calib::Rig, CliError> {
    let imu = path.with_file_name("kalibr_imu_chain.yaml");
    let imu = (imu.is_file() && imu != path).then_some(imu);
    let imu = if calib::is_basalt_json(path).map_err(CliError::msg)? {
        None
    } else {
        imu
    };
    calib::load_any(path, imu.as_deref()).map_err(CliError::msg)
}

/// The front end as the pipeline's [`FrontStage`], summing its per-frame counts.
struct Tracker {
    fe: frontend::FrontEnd,
    frames: u64,
    /// Sums over frames: cam0 tracks alive, tracks continued, new points, stereo observations.
    alive: u64,
    tracked: u64,
    detected: u64,
    secondary: u64,
    epipolar_rejected: u64,
    /// Stage times, µs: pyramids, tracking, detection, stereo matching.
    stage_us: [u64; 4],
    /// `--mcap-out`: every image and the features tracked in it go there.
    mcap: Option<mcap_out::Shared>,
    /// Time of the last frame tracked, ns.
    last_t: Option<i64>,
    /// Times the tracks were ended for a gap of more than [`TRACK_GAP_NS`] between frames.
    gap_resets: u64,
    /// The front end's own rayon pool (see [`frontend_threads`]); `None`: the global pool.
    pool: Option<rayon::ThreadPool>,
}

/// Threads of the front end's rayon pool in `rootvio run`: `RAYON_NUM_THREADS` when set,
/// else one fewer than the cores, so that the back end (the pipeline's slowest stage, on its
/// own thread) keeps a core: on 2 cores the front end then tracks on one thread, and a 20 s
/// rendered sequence runs faster end to end than with a 2-thread front end (medians of 5:
/// f64 6.2 → 6.7× real time, f32 7.1 → 8.0×).
fn frontend_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|n| *n > 0)
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map_or(1, |n| n.get())
                .saturating_sub(1)
                .max(1)
        })
}

/// Tracks are not continued across a longer time without images, ns (dropped or frozen frames):
/// the motion since the last image is beyond what optical flow follows, and a wrong match is
/// worse than a new feature.
const TRACK_GAP_NS: i64 = 500_000_000;

impl Tracker {
    fn new(fe: frontend::FrontEnd) -> Self {
        Self {
            fe,
            frames: 0,
            alive: 0,
            tracked: 0,
            detected: 0,
            secondary: 0,
            epipolar_rejected: 0,
            stage_us: [0; 4],
            mcap: None,
            last_t: None,
            gap_resets: 0,
            pool: rayon::ThreadPoolBuilder::new()
                .num_threads(frontend_threads())
                .thread_name(|i| format!("frontend-{i}"))
                .build()
                .ok(),
        }
    }

    /// Means per frame for the report's `front_end` section.
    fn summary(&self) -> serde_json::Value {
        let n = self.frames.max(1) as f64;
        let m = |v: u64| v as f64 / n;
        let ms = |k: usize| self.stage_us[k] as f64 * 1e-3 / n;
        serde_json::json!({
            "frames": self.frames,
            "tracks_alive_mean": m(self.alive),
            "tracked_mean": m(self.tracked),
            "detected_mean": m(self.detected),
            "secondary_obs_mean": m(self.secondary),
            "epipolar_rejected_mean": m(self.epipolar_rejected),
            "track_gap_resets": self.gap_resets,
            "stage_ms_mean": {
                "pyramids": ms(0),
                "tracking": ms(1),
                "detection": ms(2),
                "stereo_matching": ms(3),
            },
        })
    }
}

impl FrontStage for Tracker {
    fn track(
        &mut self,
        frame: &measurement::ImageFrame,
    ) -> Result<measurement::FeatureFrame, String> {
        if self
            .last_t
            .is_some_and(|t| frame.t_ns.saturating_sub(t) > TRACK_GAP_NS)
        {
            self.fe.reset();
            self.gap_resets += 1;
        }
        self.last_t = Some(frame.t_ns);
        let fe = &mut self.fe;
        let out = match &self.pool {
            Some(pool) => pool.install(|| fe.process(frame)),
            None => fe.process(frame),
        }
        .map_err(|e| e.to_string())?;
        let s = self.fe.stats();
        self.frames += 1;
        self.alive += s.alive as u64;
        self.tracked += s.tracked as u64;
        self.detected += s.detected as u64;
        self.secondary += out.cams.iter().skip(1).map(|c| c.len() as u64).sum::<u64>();
        self.epipolar_rejected += s.epipolar_rejected as u64;
        for (a, b) in self.stage_us.iter_mut().zip(s.time_us) {
            *a += b as u64;
        }
        if let Some(m) = &self.mcap {
            m.lock()
                .unwrap_or_else(|p| p.into_inner())
                .log_frame(frame, &out);
        }
        Ok(out)
    }
}

/// Formats of `--out-traj`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OutTrajFormat {
    /// `t tx ty tz qx qy qz qw`.
    Tum,
    /// TUM columns plus the upper triangles of the orientation and position covariances.
    Openvins,
}

/// The dataset's ground truth: the poses for the ATE and the states for `--init gt`.
fn ground_truth(info: &DatasetInfo) -> Result<Option<(Trajectory, GroundTruth)>, CliError> {
    let Some(p) = &info.ground_truth else {
        return Ok(None);
    };
    let traj = match info.format {
        DataFormat::Kitti => {
            let times = info.root.join("times.txt");
            trajectory::read_kitti(p, times.is_file().then_some(times.as_path()))
        }
        _ => trajectory::read_euroc(p),
    }
    .map_err(CliError::msg)?;
    let states = match trajectory::read_euroc_states(p) {
        Ok(s) if info.format != DataFormat::Kitti => s,
        _ => states_from_poses(&traj),
    };
    Ok(Some((traj, GroundTruth::new(states))))
}

/// Navigation states from poses alone: velocity by central differences, zero biases.
fn states_from_poses(t: &Trajectory) -> Vec<NavStateRecord> {
    let p = &t.poses;
    (0..p.len())
        .map(|k| {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(p.len() - 1));
            let dt = (p[b].t_ns - p[a].t_ns) as f64 * 1e-9;
            let vel = if dt > 0.0 {
                (p[b].pose.t - p[a].pose.t) / dt
            } else {
                nalgebra::Vector3::zeros()
            };
            NavStateRecord {
                t_ns: p[k].t_ns,
                pose: p[k].pose,
                vel,
                bias_gyro: nalgebra::Vector3::zeros(),
                bias_accel: nalgebra::Vector3::zeros(),
            }
        })
        .collect()
}

/// Fault kind names for the report: `DuplicateImuStamp` → `duplicate_imu_stamp`.
fn snake(s: &str) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

/// The whole run at precision `S`.
pub fn run<S: SqrtScalar>(a: &RunArgs, path: &Path, cfg: &RunConfig) -> Result<(), CliError> {
    let format = a.format;
    let rig = a.calib.as_deref().map(load_calib).transpose()?;
    let opts = OpenOptions {
        format,
        rig,
        ..OpenOptions::default()
    };
    let ds = Dataset::open_with(path, &opts).map_err(CliError::msg)?;
    let info = ds.info();
    let Some(mut rig) = info.rig.clone() else {
        return Err(CliError::Msg(format!(
            "{}: the dataset has no calibration; pass one with --calib",
            path.display()
        )));
    };
    let vo = cfg.run.vo;
    let images = info.format != DataFormat::Stream;
    // stereo VO on a rectified pair: the disparity offset first (a pass over the first frames)
    let mut offset_event = None;
    if vo && images && cfg.run.stereo_offset == StereoOffsetMode::Auto {
        offset_event = stereo_offset_passes::<S>(path, &opts, &mut rig, cfg, a.quiet)?;
    }
    if !vo && info.imu.is_none() {
        return Err(CliError::Msg(format!(
            "{}: the dataset has no IMU; run visual odometry with --vo",
            path.display()
        )));
    }
    let gt = ground_truth(info)?;
    let mode = match cfg.run.init {
        InitKind::Auto => match (gt.is_some(), images) {
            (false, _) => InitMode::Data,
            (true, false) => InitMode::Gt,
            (true, true) => InitMode::DataOrGt,
        },
        InitKind::Gt => {
            if gt.is_none() {
                return Err(CliError::Msg(format!(
                    "--init gt: {} has no ground truth (use --init data)",
                    path.display()
                )));
            }
            InitMode::Gt
        }
        InitKind::Data => InitMode::Data,
    };
    let init = Initializer::new(mode, gt.as_ref().map(|(_, g)| g.clone()), cfg.init);
    let mut backend: Box<dyn Backend<S>> = match cfg.run.backend {
        BackendKind::Smoother => Box::new(
            Smoother::<S>::new(cfg.smoother.clone(), &rig, vo, init).map_err(CliError::msg)?,
        ),
        BackendKind::Filter => {
            if vo {
                return Err(CliError::Msg(
                    "--backend filter is visual-inertial only (use --backend smoother for --vo)"
                        .into(),
                ));
            }
            Box::new(
                filter::Filter::<S>::new(cfg.filter.clone(), &rig, init).map_err(CliError::msg)?,
            )
        }
    };

    let total = info.frames.count;
    let bar = crate::progress::Bar::new(total as u64, "run", "frames", !a.quiet);
    let mut progress = |p: Progress| bar.set(p.frames_done as u64);
    let popts = PipelineOptions {
        mode: PipelineMode::Threaded {
            capacity: cfg.run.queue,
        },
        vo,
        time_offset_ns: rig.time_offset_ns,
        stop: Some(install_interrupt()),
        max_imu_gap_ns: backend::DEFAULT_MAX_IMU_GAP_NS,
        // the estimates go to the output files as they come (EstimateSink), not into memory
        keep_estimates: false,
    };
    // image datasets go through the front end; measurement streams are features already
    let mut tracker = match info.format {
        DataFormat::Stream => None,
        _ => Some(Tracker::new(
            frontend::FrontEnd::new(cfg.frontend.clone(), &rig).map_err(CliError::msg)?,
        )),
    };
    let mut stream = ds.measurements().map_err(CliError::msg)?;
    // the estimates are written as they come: --out-traj, --out-cov and, for the report's
    // evaluation, a scratch copy read back at the end (memory stays flat over hours of data)
    let mut sink = EstimateSink::create(a, gt.is_some())?;
    // --mcap-out: the front end logs images and features, a wrapper around the back end the
    // estimates and landmarks, as they come
    let mcap = a
        .mcap_out
        .as_deref()
        .map(McapOut::create)
        .transpose()?
        .map(McapOut::shared);
    if let (Some(t), Some(m)) = (tracker.as_mut(), &mcap) {
        t.mcap = Some(m.clone());
    }
    let mut recorded;
    let stage: &mut dyn Backend<S> = match &mcap {
        Some(m) => {
            recorded = mcap_out::Recorded {
                inner: backend.as_mut(),
                out: m,
                t_i_c: rig.cameras.iter().map(|c| c.t_i_c).collect(),
            };
            &mut recorded
        }
        None => backend.as_mut(),
    };
    let mut streamed = Streamed {
        inner: stage,
        sink: &mut sink,
    };
    let (out, failure) = run_pipeline_with_front(
        &mut streamed,
        &mut stream,
        tracker.as_mut().map(|t| t as &mut dyn FrontStage),
        &popts,
        &mut progress,
    );
    // the front end and the wrapper are done with the writer
    let mcap = mcap.map(|m| {
        if let Some(t) = tracker.as_mut() {
            t.mcap = None;
        }
        Arc::try_unwrap(m)
            .ok()
            .expect("the pipeline has ended")
            .into_inner()
            .unwrap_or_else(|p| p.into_inner())
    });
    bar.finish();
    // nothing estimated: the error alone; otherwise the outputs so far, marked partial
    if let Some(e) = &failure
        && out.estimates_n == 0
    {
        return Err(CliError::msg(e));
    }
    let stopped = match (&failure, out.interrupted) {
        (Some(e), _) => Some(e.to_string()),
        (None, true) => Some("interrupted (Ctrl-C)".to_string()),
        (None, false) => None,
    };

    let mut faults: BTreeMap<String, u64> = BTreeMap::new();
    for (k, n) in ds
        .faults()
        .counts()
        .iter()
        .chain(stream.fault_counts().iter())
    {
        *faults.entry(snake(&format!("{k:?}"))).or_default() += n;
    }
    // an IMU gap reset the back end (see PipelineOptions::max_imu_gap_ns)
    if out.imu_gaps > 0 {
        faults.insert("imu_gap".into(), out.imu_gaps);
    }
    // shorter IMU gaps (integrated across) and frames without any feature
    if out.imu_dropouts > 0 {
        faults.insert("imu_dropout".into(), out.imu_dropouts);
    }
    if out.no_feature_frames > 0 {
        faults.insert("no_features".into(), out.no_feature_frames);
    }
    // feature outliers the back end rejected: observations (smoother) or tracks failing the
    // χ² gate (filter); a clean run has some too, from the front end's wrong matches
    let counters = &backend.diagnostics().counters;
    for (key, fault) in [
        ("outlier_observations", "outlier_observations"),
        ("chi2_rejections", "outlier_tracks"),
    ] {
        if let Some(&n) = counters.get(key).filter(|n| **n > 0) {
            faults.insert(fault.into(), n);
        }
    }
    if !a.quiet {
        let opened = ds
            .faults()
            .first()
            .iter()
            .map(|f| format!("{}: {}", f.kind, f.error));
        let gaps = out.imu_gap_first.iter().cloned();
        let rejected = out.bad_input_first.iter().map(|w| format!("rejected: {w}"));
        for w in opened
            .chain(stream.warnings())
            .chain(gaps)
            .chain(rejected)
            .take(5)
        {
            eprintln!("rootvio: warning: {w}");
        }
    }
    // started from the ground truth: the estimates are in its frame (no alignment for NEES)
    let init_gt = backend
        .diagnostics()
        .events
        .iter()
        .any(|e| e.starts_with("initialized from ground truth"));
    let run_info = RunInfo {
        dataset: Some(path.display().to_string()),
        backend: backend.name().to_string(),
        variant: backend.variant(),
        precision: S::NAME.to_string(),
        vo,
        align: cfg.run.align,
        nees_align: if init_gt {
            AlignMode::None
        } else {
            cfg.run.align
        },
        faults,
        config: serde_json::to_value(cfg).map_err(CliError::msg)?,
        front_end: tracker.as_ref().map(Tracker::summary),
        stopped: stopped.clone(),
    };
    let written = sink.finish();
    // the run is over: its state goes before the evaluation, which can then reuse the memory
    let backend_name = backend.name();
    let mut diag = backend.diagnostics().clone();
    diag.events.extend(offset_event);
    drop((backend, tracker, stream));
    // the evaluation reads the estimates back as written (streamed, not held: a long run's
    // evaluation stays within the run's memory): the report's figures are those of
    // `rootvio eval` on the output
    let est_src = match &written.eval {
        Some(Ok(p)) => backend::Estimates::File(p),
        Some(Err(e)) => backend::Estimates::Unreadable(e),
        None => backend::Estimates::Kept,
    };
    let report = RunReport::build(run_info, &out, &diag, gt.as_ref().map(|(t, _)| t), est_src);
    // the recording's ground truth and the plots need the estimates themselves
    let est = match (&written.eval, &gt) {
        (Some(Ok(p)), Some(_)) if a.mcap_out.is_some() || a.plot.is_some() => {
            trajectory::read_openvins(p).unwrap_or_default()
        }
        _ => Trajectory::default(),
    };
    out!("{}", report.summary());
    // the recording first (an error in a later output does not lose it); its own error after
    // the other outputs
    let mcap_written = match (mcap, &a.mcap_out) {
        (Some(mut m), Some(p)) => {
            if let Some((g, _)) = &gt {
                m.log_ground_truth(g, &gt_to_estimate(g, &est, init_gt, cfg.run.align));
            }
            let r = m.finish();
            if r.is_ok() {
                outln!("Foxglove recording written to {}", p.display());
            }
            r
        }
        _ => Ok(()),
    };
    if let Some(p) = &a.out_traj {
        written
            .traj
            .expect("created with --out-traj")
            .map_err(CliError::Msg)?
            .commit()?;
        outln!("trajectory written to {}", p.display());
    }
    if let Some(p) = &a.out_cov {
        let cov = written.cov.expect("created with --out-cov");
        if written.n == 0 || written.n_cov < written.n {
            return Err(CliError::Msg(format!(
                "--out-cov {}: the {} back end gives no pose covariance",
                p.display(),
                backend_name
            )));
        }
        cov.map_err(CliError::Msg)?.commit()?;
        outln!("covariances written to {}", p.display());
    }
    if let Some(p) = &a.report {
        write_atomic(p, |tmp| {
            std::fs::write(tmp, report.to_json() + "\n")
                .map_err(|e| CliError::Msg(format!("{}: {e}", p.display())))
        })?;
        outln!("report written to {}", p.display());
    }
    if let Some(dir) = &a.plot {
        let mut files = Vec::new();
        if let Some((g, _)) = &gt {
            let opt = eval::EvalOptions {
                align: cfg.run.align,
                ..Default::default()
            };
            let ev = eval::evaluate(g, &est, &opt).map_err(CliError::msg)?;
            files.extend(eval::plot::write_plots(&ev, dir).map_err(CliError::msg)?);
        }
        let d = &diag;
        if !d.gauge.is_empty() {
            files.extend(gauge_plot(
                d,
                dir,
                &format!("{} {}", report.variant, S::NAME),
            )?);
        }
        if d.series
            .keys()
            .any(|k| k == "cond_f" || k == "cond_r" || k.starts_with("calib."))
        {
            files.extend(filter_plot(
                d,
                dir,
                &format!("{} {}", report.variant, S::NAME),
            )?);
        }
        outln!("{} plot files written to {}", files.len(), dir.display());
    }
    mcap_written?;
    match (failure, out.interrupted) {
        (Some(e), _) => Err(CliError::Msg(format!(
            "{e}; the outputs hold the {} estimates before it, marked partial",
            out.estimates_n
        ))),
        (None, true) => Err(CliError::Interrupted(format!(
            "stopped after {} frames; the outputs hold what was estimated, marked partial",
            out.frames
        ))),
        (None, false) => Ok(()),
    }
}

/// Passes of [`stereo_offset_pass`] at most: each runs on the trajectory the previous
/// correction gave, and the offsets shrink to a fixed point (the first pass reads about three
/// quarters of it: its trajectory is distorted by the offset it measures, not only scaled).
/// KITTI 01's excerpt: −0.73, then −0.17 px (under the bar).
const STEREO_OFFSET_PASSES: usize = 3;

/// [`stereo_offset_pass`] until the offset is no longer significant, at most
/// [`STEREO_OFFSET_PASSES`] times; the report's event line (`None`: not a rectified pair).
fn stereo_offset_passes<S: SqrtScalar>(
    path: &Path,
    opts: &OpenOptions,
    rig: &mut calib::Rig,
    cfg: &RunConfig,
    quiet: bool,
) -> Result<Option<String>, CliError> {
    let cx1_start = rig.cameras.get(1).map(|c| c.camera.params()[2]);
    let mut lines = Vec::new();
    for _ in 0..STEREO_OFFSET_PASSES {
        match stereo_offset_pass::<S>(path, opts, rig, cfg)? {
            None => break,
            Some((line, applied)) => {
                if !quiet {
                    eprintln!("rootvio: {line}");
                }
                lines.push(line);
                if !applied {
                    break;
                }
            }
        }
    }
    if lines.is_empty() {
        return Ok(None);
    }
    let cx = rig.cameras[1].camera.params()[2];
    Ok(Some(format!(
        "{}; cam1 cx {:.2} → {:.2} px in all",
        lines.join("; "),
        cx1_start.unwrap_or(cx),
        cx
    )))
}

/// One pass of stereo VO's disparity-offset estimation ([`StereoOffsetMode::Auto`]): on a
/// rectified pinhole pair, runs the front end and the smoother over the first
/// `run.stereo_offset_frames` frames (one thread, nothing written; their features are held,
/// a few kB per frame), fits the disparity offset from the tracks and the estimated trajectory
/// ([`backend::stereo_offset`]), and moves the second camera's principal point by it when it
/// is significant (over 0.2 px and 4 standard errors). Returns its line and whether it moved
/// the principal point (`None`: not a rectified pair, or the first frames failed).
fn stereo_offset_pass<S: SqrtScalar>(
    path: &Path,
    opts: &OpenOptions,
    rig: &mut calib::Rig,
    cfg: &RunConfig,
) -> Result<Option<(String, bool)>, CliError> {
    let [c0, c1, ..] = rig.cameras.as_slice() else {
        return Ok(None);
    };
    let t_c0_c1 = c0.t_i_c.inverse() * c1.t_i_c;
    let Some(pair) = backend::stereo_offset::rectified_pair(&c0.camera, &c1.camera, &t_c0_c1)
    else {
        return Ok(None);
    };
    let ds = Dataset::open_with(path, opts).map_err(CliError::msg)?;
    let init = Initializer::new(InitMode::Data, None, cfg.init);
    let mut smoother =
        Smoother::<S>::new(cfg.smoother.clone(), rig, true, init).map_err(CliError::msg)?;
    let mut fe = frontend::FrontEnd::new(cfg.frontend.clone(), rig).map_err(CliError::msg)?;
    let mut frames = Vec::new();
    let mut front = |f: &measurement::ImageFrame| {
        let out = fe.process(f).map_err(|e| e.to_string())?;
        frames.push(out.clone());
        Ok(out)
    };
    let n_max = cfg.run.stereo_offset_frames;
    let mut seen = 0usize;
    let stream = ds.measurements().map_err(CliError::msg)?.take_while(|m| {
        if matches!(m, Ok(measurement::Measurement::Images(_))) {
            seen += 1;
        }
        seen <= n_max
    });
    let popts = PipelineOptions {
        mode: PipelineMode::SingleThread,
        vo: true,
        time_offset_ns: rig.time_offset_ns,
        stop: Some(install_interrupt()),
        max_imu_gap_ns: backend::DEFAULT_MAX_IMU_GAP_NS,
        keep_estimates: true,
    };
    let (out, failure) = run_pipeline_with_front(
        &mut smoother,
        stream,
        Some(&mut front as &mut dyn FrontStage),
        &popts,
        &mut |_| {},
    );
    if failure.is_some() {
        // the run proper meets the same fault and reports it
        return Ok(None);
    }
    let t_i_c0 = c0.t_i_c;
    let poses: std::collections::HashMap<i64, geometry::SE3<f64>> = out
        .estimates
        .iter()
        .map(|e| {
            (
                e.t_ns - rig.time_offset_ns,
                e.state.t_w_i.cast::<f64>() * t_i_c0,
            )
        })
        .collect();
    let Some(fit) = backend::stereo_offset::estimate(&pair, &frames, &poses) else {
        return Ok(Some((
            format!(
                "stereo offset: not estimated (too few stereo observations with temporal parallax in the first {} frames)",
                frames.len()
            ),
            false,
        )));
    };
    let apply = fit.offset_px.abs() > 0.2 && fit.offset_px.abs() > 4.0 * fit.sigma_px;
    let line = format!(
        "stereo offset: {:+.2} ± {:.2} px over {} observations of the first {} frames (scale {:.3}, residual {:.2} px); {}",
        fit.offset_px,
        fit.sigma_px,
        fit.n,
        frames.len(),
        fit.scale,
        fit.residual_px,
        if apply {
            format!(
                "cam1 cx {:.2} → {:.2} px",
                pair.cx1,
                pair.cx1 - fit.offset_px
            )
        } else {
            "calibration kept".to_string()
        }
    );
    if apply {
        let cam = &mut rig.cameras[1].camera;
        let mut p = cam.params();
        p[2] -= fit.offset_px;
        *cam = camera::Camera::from_params(cam.kind(), &p).map_err(CliError::msg)?;
    }
    Ok(Some((line, apply)))
}

/// Set by the Ctrl-C handler; the pipeline stops at its next item.
static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Installs the Ctrl-C (SIGINT/SIGTERM) handler once; returns the flag it sets. A second
/// Ctrl-C while the outputs are written ends the process at once.
fn install_interrupt() -> &'static std::sync::atomic::AtomicBool {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // if a handler exists already (embedding code), rely on it
        let _ = ctrlc::set_handler(|| {
            if INTERRUPTED.swap(true, std::sync::atomic::Ordering::Relaxed) {
                std::process::exit(130);
            }
        });
    });
    &INTERRUPTED
}

/// The ground truth's frame into the estimate's (for `--mcap-out`): the identity when the run
/// started from the ground truth, else the inverse of the report's alignment (identity when
/// the alignment cannot be computed).
fn gt_to_estimate(
    gt: &Trajectory,
    traj: &Trajectory,
    init_gt: bool,
    align: AlignMode,
) -> geometry::SE3<f64> {
    if init_gt {
        return geometry::SE3::identity();
    }
    let opt = eval::EvalOptions {
        align,
        ..Default::default()
    };
    match eval::evaluate(gt, traj, &opt) {
        // p_gt = R p_est + t (s = 1 for se3 / posyaw)
        Ok(ev) => geometry::SE3::new(ev.series.alignment.r, ev.series.alignment.t).inverse(),
        Err(_) => geometry::SE3::identity(),
    }
}

/// The temporary name [`write_atomic`] (and `--mcap-out`) writes `path` under: `.NAME.tmp-PID`
/// in the same folder.
pub(crate) fn temp_path(path: &Path) -> Result<PathBuf, CliError> {
    let name = path
        .file_name()
        .ok_or_else(|| CliError::Msg(format!("{}: not a file name", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    Ok(path.with_file_name(tmp_name))
}

/// An output written through a temporary file (like [`write_atomic`]) while the run goes on:
/// [`TempOut::commit`] renames it into place; dropped uncommitted, the temporary file goes.
struct TempOut {
    tmp: PathBuf,
    path: PathBuf,
    done: bool,
}

impl TempOut {
    fn new(path: &Path) -> Result<Self, CliError> {
        Ok(Self {
            tmp: temp_path(path)?,
            path: path.to_path_buf(),
            done: false,
        })
    }

    /// A scratch file in the system's temporary folder, removed when dropped.
    fn scratch(what: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let tmp =
            std::env::temp_dir().join(format!("rootvio-{what}-{}-{nanos}.txt", std::process::id()));
        Self {
            path: tmp.clone(),
            tmp,
            done: false,
        }
    }

    fn commit(mut self) -> Result<(), CliError> {
        std::fs::rename(&self.tmp, &self.path)
            .map_err(|e| CliError::Msg(format!("{}: {e}", self.path.display())))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for TempOut {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// One output the estimates stream into; the first write error is kept and ends the writing.
struct Streaming<W> {
    w: Option<W>,
    out: TempOut,
    err: Option<String>,
}

impl<W> Streaming<W> {
    fn put(&mut self, f: impl FnOnce(&mut W) -> trajectory::Result<()>) {
        if let Some(w) = self.w.as_mut()
            && let Err(e) = f(w)
        {
            self.err = Some(e.to_string());
            self.w = None;
        }
    }
}

/// Where the estimates go as the back end gives them: `--out-traj` (in its format),
/// `--out-cov`, and an OpenVINS copy with covariances that the report's evaluation reads back
/// (when there is ground truth). Nothing per estimate stays in memory.
struct EstimateSink {
    traj: Option<Streaming<trajectory::PoseWriter>>,
    with_cov: bool,
    cov: Option<Streaming<trajectory::Cov6Writer>>,
    eval: Option<Streaming<trajectory::PoseWriter>>,
    n: usize,
    n_cov: usize,
}

/// What [`EstimateSink::finish`] leaves: the outputs, complete under their temporary names,
/// for [`TempOut::commit`]; the scratch copy for the evaluation (or why it failed).
struct Written {
    traj: Option<Result<TempOut, String>>,
    cov: Option<Result<TempOut, String>>,
    eval: Option<Result<PathBuf, String>>,
    /// Keeps the scratch copy until the end of the run.
    _eval_file: Option<TempOut>,
    n: usize,
    n_cov: usize,
}

impl EstimateSink {
    fn create(a: &RunArgs, eval: bool) -> Result<Self, CliError> {
        let pose_writer = |out: TempOut, format| -> Result<_, CliError> {
            let w = trajectory::PoseWriter::create(&out.tmp, format).map_err(CliError::msg)?;
            Ok(Streaming {
                w: Some(w),
                out,
                err: None,
            })
        };
        let traj = match &a.out_traj {
            Some(p) => Some(pose_writer(
                TempOut::new(p)?,
                match a.out_traj_format {
                    OutTrajFormat::Tum => trajectory::Format::Tum,
                    OutTrajFormat::Openvins => trajectory::Format::OpenVins,
                },
            )?),
            None => None,
        };
        let cov = match &a.out_cov {
            Some(p) => {
                let out = TempOut::new(p)?;
                let w = trajectory::Cov6Writer::create(&out.tmp).map_err(CliError::msg)?;
                Some(Streaming {
                    w: Some(w),
                    out,
                    err: None,
                })
            }
            None => None,
        };
        let eval = if eval {
            Some(pose_writer(
                TempOut::scratch("estimates"),
                trajectory::Format::OpenVins,
            )?)
        } else {
            None
        };
        Ok(Self {
            with_cov: a.out_traj_format == OutTrajFormat::Openvins,
            traj,
            cov,
            eval,
            n: 0,
            n_cov: 0,
        })
    }

    fn put<S: SqrtScalar>(&mut self, e: &backend::Estimate<S>) {
        let p = trajectory::StampedPose {
            t_ns: e.t_ns,
            pose: e.state.t_w_i.cast(),
        };
        let r = p.pose.r.matrix();
        let pc = e
            .pose_cov
            .as_ref()
            .map(|c| backend::report::pose_cov(&r, c));
        self.n += 1;
        self.n_cov += usize::from(pc.is_some());
        let write = |w: &mut trajectory::PoseWriter, cov: bool| match (&pc, cov) {
            (Some(c), true) => w.write_with_cov(&p, c),
            _ => w.write(&p),
        };
        let with_cov = self.with_cov;
        if let Some(t) = self.traj.as_mut() {
            t.put(|w| write(w, with_cov));
        }
        if let Some(t) = self.eval.as_mut() {
            t.put(|w| write(w, true));
        }
        if let (Some(t), Some(c)) = (self.cov.as_mut(), &e.pose_cov) {
            let c6 = trajectory::StampedCov6 {
                t_ns: e.t_ns,
                cov: backend::report::pose_cov6(&r, c),
            };
            t.put(|w| w.write(&c6));
        }
    }

    /// Flushes every output; a write error is the error of that output (`--out-traj` and
    /// `--out-cov`: returned when it is committed, see [`Written`]).
    fn finish(self) -> Written {
        fn done<W>(
            s: Option<Streaming<W>>,
            fin: impl FnOnce(W) -> trajectory::Result<()>,
        ) -> Option<(TempOut, Option<String>)> {
            let mut s = s?;
            if let Some(w) = s.w.take()
                && let Err(e) = fin(w)
            {
                s.err.get_or_insert(e.to_string());
            }
            Some((s.out, s.err))
        }
        let failed = |o: Option<(TempOut, Option<String>)>| {
            // an error drops the temporary file
            o.map(|(out, err)| match err {
                Some(e) => Err(e),
                None => Ok(out),
            })
        };
        let traj = failed(done(self.traj, trajectory::PoseWriter::finish));
        let cov = failed(done(self.cov, trajectory::Cov6Writer::finish));
        let (eval, eval_file) = match done(self.eval, trajectory::PoseWriter::finish) {
            Some((out, None)) => (Some(Ok(out.tmp.clone())), Some(out)),
            Some((out, Some(e))) => (Some(Err(e)), Some(out)),
            None => (None, None),
        };
        Written {
            traj,
            cov,
            eval,
            _eval_file: eval_file,
            n: self.n,
            n_cov: self.n_cov,
        }
    }
}

/// The back end with its estimates streamed into an [`EstimateSink`].
struct Streamed<'a, S: SqrtScalar> {
    inner: &'a mut dyn Backend<S>,
    sink: &'a mut EstimateSink,
}

impl<S: SqrtScalar> Backend<S> for Streamed<'_, S> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn variant(&self) -> String {
        self.inner.variant()
    }
    fn add_imu(&mut self, sample: &measurement::ImuSample) -> Result<(), backend::BackendError> {
        self.inner.add_imu(sample)
    }
    fn add_frame(
        &mut self,
        frame: &measurement::FeatureFrame,
    ) -> Result<Option<backend::Estimate<S>>, backend::BackendError> {
        let r = self.inner.add_frame(frame);
        if let Ok(Some(e)) = &r {
            self.sink.put(e);
        }
        r
    }
    fn reset(&mut self, why: &str) {
        self.inner.reset(why)
    }
    fn diagnostics(&self) -> &backend::Diagnostics {
        self.inner.diagnostics()
    }
    fn landmarks(&self) -> Vec<nalgebra::Vector3<f64>> {
        self.inner.landmarks()
    }
    fn time_offset_ns(&self) -> Option<i64> {
        self.inner.time_offset_ns()
    }
}

/// Writes `path` through a temporary file in the same folder, renamed into place when complete
/// (a reader never sees a half-written file, and an old file survives a failed write).
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), CliError>,
) -> Result<(), CliError> {
    let tmp = temp_path(path)?;
    let r = write(&tmp).and_then(|()| {
        std::fs::rename(&tmp, path).map_err(|e| CliError::Msg(format!("{}: {e}", path.display())))
    });
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// The filter's diagnostics over time (seed 000 Fig. 4): log10 of the condition number of F per
/// update, and the online calibration's convergence: time offset, and each camera's extrinsic
/// translation and rotation as the change from their starting values.
fn filter_plot(
    d: &backend::Diagnostics,
    dir: &Path,
    what: &str,
) -> Result<Vec<std::path::PathBuf>, CliError> {
    let t0 = d
        .series
        .values()
        .filter_map(|v| v.first().map(|p| p.0))
        .min()
        .unwrap_or(0);
    let t = |ns: i64| (ns - t0) as f64 * 1e-9;
    // a series as (t [s], scale · (v - v_0)) or (t, f(v))
    let rel = |name: &str, scale: f64| -> Vec<(f64, f64)> {
        let v = &d.series[name];
        let v0 = v.first().map_or(0.0, |p| p.1);
        v.iter().map(|&(ns, x)| (t(ns), scale * (x - v0))).collect()
    };
    let names = |suffix: &str| -> Vec<String> {
        d.series
            .keys()
            .filter(|k| k.starts_with("calib.cam") && k.ends_with(suffix))
            .cloned()
            .collect()
    };
    let label = |k: &str| {
        // calib.cam0.t_i_c.x_m -> cam0 x
        let parts: Vec<&str> = k.split('.').collect();
        format!(
            "{} {}",
            parts.get(1).unwrap_or(&""),
            parts
                .last()
                .map_or("", |p| p.split('_').next().unwrap_or(""))
        )
    };
    let (trans, rot) = (names("_m"), names("_rad"));
    let (trans_l, rot_l): (Vec<String>, Vec<String>) = (
        trans.iter().map(|k| label(k)).collect(),
        rot.iter().map(|k| label(k)).collect(),
    );
    // the SRF records cond(F), the SRIF cond(R) (seed 000 Fig. 4 bottom)
    let cond_of = match d.series.get("cond_r") {
        Some(c) => ("R", Some(c), "log10 cond(R) [-]", "cond(R)"),
        None => ("F", d.series.get("cond_f"), "log10 cond(F) [-]", "cond(F)"),
    };
    let titles = [
        format!("Condition number of {} per update ({what})", cond_of.0),
        format!("Time offset estimate t_d ({what})"),
        format!("Extrinsic translation p_I_C change from its start ({what})"),
        format!("Extrinsic rotation R_I_C change from its start ({what})"),
    ];
    let mut panels = Vec::new();
    if let Some(c) = cond_of.1 {
        panels.push(eval::plot::Panel {
            title: &titles[0],
            xlabel: "time [s]",
            ylabel: cond_of.2,
            series: vec![(
                cond_of.3,
                c.iter()
                    .map(|&(ns, v)| (t(ns), v.max(1.0).log10()))
                    .collect(),
            )],
        });
    }
    if let Some(v) = d.series.get("calib.time_offset_ms") {
        panels.push(eval::plot::Panel {
            title: &titles[1],
            xlabel: "time [s]",
            ylabel: "t_d [ms]",
            series: vec![("t_d", v.iter().map(|&(ns, x)| (t(ns), x)).collect())],
        });
    }
    let deg = 180.0 / std::f64::consts::PI;
    for (keys, labels, title, ylabel, scale) in [
        (&trans, &trans_l, &titles[2], "change [mm]", 1e3),
        (&rot, &rot_l, &titles[3], "change [deg]", deg),
    ] {
        if !keys.is_empty() {
            panels.push(eval::plot::Panel {
                title,
                xlabel: "time [s]",
                ylabel,
                series: keys
                    .iter()
                    .zip(labels)
                    .map(|(k, l)| (l.as_str(), rel(k, scale)))
                    .collect(),
            });
        }
    }
    eval::plot::write_series(&dir.join("filter"), &panels).map_err(CliError::msg)
}

/// The gauge diagnostics over time (seed 001 Figs. 1 and 4): log10 |ΔE_m| per perturbation
/// direction and the smallest eigenvalue of the prior's Hessian.
fn gauge_plot(
    d: &backend::Diagnostics,
    dir: &Path,
    what: &str,
) -> Result<Vec<std::path::PathBuf>, CliError> {
    let t0 = d.gauge[0].t_ns;
    let t = |ns: i64| (ns - t0) as f64 * 1e-9;
    let lg = |v: f64| v.abs().max(1e-30).log10();
    type Pick = fn(&backend::GaugeEntry) -> f64;
    let dirs: [(&str, Pick); 7] = [
        ("x", |g| g.de.x),
        ("y", |g| g.de.y),
        ("z", |g| g.de.z),
        ("roll", |g| g.de.roll),
        ("pitch", |g| g.de.pitch),
        ("yaw", |g| g.de.yaw),
        ("random", |g| g.de.random),
    ];
    let series = dirs
        .iter()
        .map(|(n, f)| (*n, d.gauge.iter().map(|g| (t(g.t_ns), lg(f(g)))).collect()))
        .collect();
    let title1 =
        format!("Prior cost change for unit perturbations of the linearization point ({what})");
    let title2 = format!("Smallest eigenvalue of the prior Hessian H_m = J_m^T J_m ({what})");
    let sign_log = |v: f64| v.signum() * (1.0 + v.abs() / 1e-12).log10();
    let panels = [
        eval::plot::Panel {
            title: &title1,
            xlabel: "time [s]",
            ylabel: "log10 |dE_m| [-]",
            series,
        },
        eval::plot::Panel {
            title: &title2,
            xlabel: "time [s]",
            ylabel: "sign(s) log10(1 + |s|/1e-12)",
            series: vec![(
                "sigma_min",
                d.gauge
                    .iter()
                    .map(|g| (t(g.t_ns), sign_log(g.min_eig)))
                    .collect(),
            )],
        },
    ];
    eval::plot::write_series(&dir.join("gauge"), &panels).map_err(CliError::msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct P {
        #[command(flatten)]
        a: RunArgs,
    }

    fn args(v: &[&str]) -> RunArgs {
        P::try_parse_from(std::iter::once("run").chain(v.iter().copied()))
            .unwrap()
            .a
    }

    #[test]
    fn flags_override_the_file_and_print_config_reads_back() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("c.toml");
        std::fs::write(
            &f,
            "[run]\nprecision = \"f32\"\nalign = \"posyaw\"\n[smoother]\nopt = \"sc\"\nmax_kfs = 5\n",
        )
        .unwrap();
        let fs = f.to_str().unwrap();
        let c = effective_config(&args(&["--config", fs])).unwrap();
        assert_eq!(c.run.precision, Precision::F32);
        assert_eq!(c.run.align, AlignMode::PosYaw);
        assert_eq!((c.smoother.opt, c.smoother.max_kfs), (OptKind::Sc, 5));
        let c = effective_config(&args(&[
            "--config",
            fs,
            "--precision",
            "f64",
            "--opt",
            "ns",
            "--marg",
            "sc-ldlt",
            "--threads",
            "2",
            "--vo",
            "--init",
            "data",
            "--align",
            "none",
        ]))
        .unwrap();
        assert_eq!(c.run.precision, Precision::F64);
        assert_eq!(
            (c.smoother.opt, c.smoother.marg),
            (OptKind::Ns, MargKind::ScLdlt)
        );
        assert_eq!((c.smoother.threads, c.smoother.max_kfs), (2, 5));
        assert!(c.run.vo);
        assert_eq!((c.run.init, c.run.align), (InitKind::Data, AlignMode::None));
        // what --print-config prints, --config reads back to the same configuration
        std::fs::write(&f, c.to_toml()).unwrap();
        assert_eq!(effective_config(&args(&["--config", fs])).unwrap(), c);
        assert!(
            P::try_parse_from(["run", "--marg", "qr"]).is_err(),
            "an unknown --marg is a usage error"
        );
        let e = effective_config(&args(&["--threads", "0"])).unwrap_err();
        assert!(e.to_string().contains("--threads"), "{e}");
    }

    #[test]
    fn missing_dataset_is_not_available() {
        let e = execute(args(&[
            "--backend",
            "filter",
            "--dataset",
            "/nonexistent/x",
        ]))
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x"), "{e}");
        let e = execute(args(&["--dataset", "/nonexistent/rootvio"])).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/rootvio"), "{e}");
    }

    #[test]
    fn states_from_poses_differentiate() {
        let poses = (0..3)
            .map(|k| trajectory::StampedPose {
                t_ns: k * 500_000_000,
                pose: geometry::SE3::new(
                    geometry::SO3::identity(),
                    nalgebra::Vector3::new(k as f64, 0.0, 0.0),
                ),
            })
            .collect();
        let s = states_from_poses(&Trajectory::from_poses(poses));
        assert!(s.iter().all(|r| (r.vel.x - 2.0).abs() < 1e-12));
        assert_eq!(snake("DuplicateImuStamp"), "duplicate_imu_stamp");
    }
}
