//! Streaming dataset readers (EuRoC/TUM-VI ASL, KITTI odometry, ROS 2 MCAP, measurement
//! streams), format detection, and whole-dataset validation for `rootvio info`.
//!
//! [`Dataset::open`] detects the format, reads the index files (CSV, times, MCAP channel
//! table) and the calibration, without decoding images. [`Dataset::measurements`] then yields
//! one time-ordered stream of [`Measurement`]s: IMU samples, and image frames (decoded ahead
//! on a worker thread through a bounded channel, so memory does not grow with the sequence)
//! or feature frames. [`validate`] reads everything like a linter and reports every problem.
//!
//! Errors name the file and line (or the MCAP topic and message index). Recoverable problems
//! (a duplicated IMU stamp, one unreadable image) are skipped and counted as [`Fault`]s.

mod csv;
mod error;
mod euroc;
mod image;
mod kitti;
mod ros;
mod stream;
mod text;
mod worker;

pub use crate::csv::Span;
pub use crate::error::{DatasetError, Fault, FaultKind, FaultLog};
pub use crate::image::check_png;
pub use crate::ros::{
    MCAP_CALIB_FILE, MCAP_GROUND_TRUTH_FILE, MCAP_IMU_CALIB_FILE, Ros2McapWriter, TopicInfo,
    TopicKind,
};
pub use crate::stream::{FEATURES_HEADER, LANDMARKS_HEADER, StreamWriter};
pub use calib::Rig;
pub use measurement::Measurement;

use crate::error::Sink;
use crate::worker::{FrameJob, ImageImuMerge, ImageWorker, lock};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A dataset layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// EuRoC MAV / TUM-VI ASL folder (`mav0/`).
    Euroc,
    /// KITTI odometry sequence (`sequences/NN/`).
    Kitti,
    /// ROS 2 recording in MCAP (CDR messages).
    Mcap,
    /// Measurement stream (`imu0/data.csv`, `camN/features.csv`).
    Stream,
}

impl Format {
    /// Human name.
    pub fn name(self) -> &'static str {
        match self {
            Format::Euroc => "EuRoC/TUM-VI (ASL)",
            Format::Kitti => "KITTI odometry",
            Format::Mcap => "ROS 2 MCAP",
            Format::Stream => "measurement stream",
        }
    }
}

impl Format {
    /// The names [`FromStr`](std::str::FromStr) accepts (`--format`), in declaration order.
    pub const NAMES: &'static [&'static str] = &["euroc", "kitti", "mcap", "stream"];
    /// The name `FromStr` reads back.
    pub fn key(self) -> &'static str {
        match self {
            Format::Euroc => "euroc",
            Format::Kitti => "kitti",
            Format::Mcap => "mcap",
            Format::Stream => "stream",
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "euroc" => Ok(Format::Euroc),
            "kitti" => Ok(Format::Kitti),
            "mcap" => Ok(Format::Mcap),
            "stream" => Ok(Format::Stream),
            _ => Err(format!(
                "unknown dataset format '{s}' (one of: auto, {})",
                Format::NAMES.join(", ")
            )),
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Detects the format from the layout of `path` (nothing is parsed beyond MCAP's magic).
pub fn detect_format(path: &Path) -> Result<Format, DatasetError> {
    let meta = std::fs::metadata(path).map_err(|e| DatasetError::io(path, e))?;
    if meta.is_file() {
        return if ros::has_mcap_magic(path) {
            Ok(Format::Mcap)
        } else {
            Err(DatasetError::file(
                path,
                "a file that is not an MCAP recording (no MCAP magic); pass a dataset folder or a .mcap file",
            ))
        };
    }
    if euroc::resolve(path).is_some() {
        return Ok(Format::Euroc);
    }
    if path.join("cam0/features.csv").is_file() {
        return Ok(Format::Stream);
    }
    if kitti::looks_like(path) {
        return Ok(Format::Kitti);
    }
    if ros::find_mcap_in_dir(path).is_some() {
        return Ok(Format::Mcap);
    }
    Err(DatasetError::file(
        path,
        "cannot tell the dataset format: expected mav0/ (EuRoC/TUM-VI), sequences/NN/ or \
         times.txt + image_0/ (KITTI), cam0/features.csv (measurement stream) or a .mcap file",
    ))
}

/// Options for opening a dataset.
#[derive(Clone, Debug, Default)]
pub struct OpenOptions {
    /// Format; detected from the layout when `None`.
    pub format: Option<Format>,
    /// MCAP: image topics (one per camera, in camera order); auto-detected when empty.
    pub image_topics: Vec<String>,
    /// MCAP: IMU topic; auto-detected when `None`.
    pub imu_topic: Option<String>,
    /// A rig calibration to use instead of the dataset's own (required for an MCAP without
    /// a `kalibr_imucam_chain.yaml` beside it; datasets carry theirs otherwise).
    pub rig: Option<Rig>,
}

/// One camera's stream as found in the index.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraStream {
    /// `cam0`, `image_0`, or the MCAP topic.
    pub name: String,
    /// Frames listed for this camera (before pairing).
    pub frames: Span,
    /// Image size (width, height), from the calibration or the first image's header.
    pub image_size: Option<(u32, u32)>,
    /// Feature observations (measurement streams).
    pub observations: Option<usize>,
}

/// The IMU stream as found in the index.
#[derive(Clone, Debug, PartialEq)]
pub struct ImuStream {
    /// `imu0` or the MCAP topic.
    pub name: String,
    /// Rows / messages.
    pub samples: Span,
}

/// What a dataset holds, from its index and calibration files.
#[derive(Clone, Debug)]
pub struct DatasetInfo {
    /// Format.
    pub format: Format,
    /// The folder or file that was opened (for EuRoC the `mav0` folder, for KITTI the sequence).
    pub root: PathBuf,
    /// The rig calibration, when the dataset has one (or one was given).
    pub rig: Option<Rig>,
    /// Files the calibration was read from.
    pub calib_files: Vec<PathBuf>,
    /// Ground-truth file, when present.
    pub ground_truth: Option<PathBuf>,
    /// Cameras, in camera order.
    pub cameras: Vec<CameraStream>,
    /// Synchronized (multi-)camera frames the stream will yield (at most; unreadable images drop theirs).
    pub frames: Span,
    /// IMU, when present.
    pub imu: Option<ImuStream>,
    /// MCAP: every channel of the file with its message count.
    pub topics: Vec<TopicInfo>,
}

impl DatasetInfo {
    /// Number of cameras.
    pub fn camera_count(&self) -> usize {
        self.cameras.len()
    }

    /// Image size of cam0 (width, height).
    pub fn image_size(&self) -> Option<(u32, u32)> {
        self.cameras.first().and_then(|c| c.image_size)
    }

    /// Mean camera frame rate, Hz.
    pub fn camera_rate_hz(&self) -> Option<f64> {
        self.frames.rate_hz()
    }

    /// Mean IMU rate, Hz.
    pub fn imu_rate_hz(&self) -> Option<f64> {
        self.imu.as_ref().and_then(|i| i.samples.rate_hz())
    }

    /// First and last time stamp of any measurement, ns.
    pub fn time_span_ns(&self) -> Option<(i64, i64)> {
        let spans = self
            .imu
            .iter()
            .map(|i| i.samples)
            .chain(std::iter::once(self.frames))
            .filter(|s| s.count > 0);
        spans.fold(None, |acc, s| match acc {
            None => Some((s.first_ns, s.last_ns)),
            Some((a, b)) => Some((a.min(s.first_ns), b.max(s.last_ns))),
        })
    }

    /// Duration from the first to the last measurement, seconds.
    pub fn duration_s(&self) -> f64 {
        self.time_span_ns()
            .map(|(a, b)| (b - a) as f64 * 1e-9)
            .unwrap_or(0.0)
    }
}

/// How the stream is produced.
#[derive(Clone, Debug)]
pub(crate) enum Source {
    /// PNG frames (EuRoC, KITTI) with an optional IMU csv.
    Images {
        jobs: Arc<[FrameJob]>,
        sizes: Vec<(u32, u32)>,
        imu: Option<PathBuf>,
    },
    /// Feature csvs with an optional IMU csv.
    Features {
        cams: Vec<PathBuf>,
        imu: Option<PathBuf>,
    },
    /// An MCAP file.
    Mcap(ros::McapPlan),
}

/// An opened dataset: its description and what is needed to stream it.
#[derive(Debug)]
pub struct Dataset {
    info: DatasetInfo,
    source: Source,
    faults: FaultLog,
}

/// The result of [`validate`]: what the dataset holds and every problem found.
#[derive(Debug)]
pub struct Report {
    /// The description, when the dataset could be indexed at all.
    pub info: Option<DatasetInfo>,
    /// Errors: each makes the dataset (or part of it) unusable.
    pub errors: Vec<DatasetError>,
    /// Errors beyond the ones kept in `errors` (only counted).
    pub errors_omitted: usize,
    /// Recoverable faults: the reader skips these items.
    pub faults: FaultLog,
    /// The image files the stream would decode (EuRoC, KITTI; empty for MCAP and feature
    /// streams), for a full decode check with [`check_png`].
    pub images: Vec<PathBuf>,
}

impl Report {
    /// True when the dataset can be used (no errors).
    pub fn usable(&self) -> bool {
        self.info.is_some() && self.errors.is_empty()
    }
}

fn scan(path: &Path, opts: &OpenOptions, sink: &mut Sink) -> Option<(DatasetInfo, Source)> {
    let format = match opts.format {
        Some(f) => f,
        None => match detect_format(path) {
            Ok(f) => f,
            Err(e) => {
                sink.error(e);
                return None;
            }
        },
    };
    let lint = !sink.strict;
    let mut out = match format {
        Format::Euroc => euroc::scan(path, opts.rig.is_some(), lint, sink),
        Format::Kitti => kitti::scan(path, lint, sink),
        Format::Stream => stream_scan(path, opts.rig.is_some(), lint, sink),
        Format::Mcap => ros::scan(path, opts, sink),
    }?;
    if let Some(rig) = &opts.rig {
        out.0.rig = Some(rig.clone());
        out.0.calib_files.clear();
    }
    Some(out)
}

impl Dataset {
    /// Opens a dataset, detecting its format. Fails on the first error (with file and line).
    pub fn open(path: &Path) -> Result<Dataset, DatasetError> {
        Self::open_with(path, &OpenOptions::default())
    }

    /// Opens a dataset with options.
    pub fn open_with(path: &Path, opts: &OpenOptions) -> Result<Dataset, DatasetError> {
        let mut sink = Sink::new(true);
        let found = scan(path, opts, &mut sink);
        if let Some(e) = sink.errors.into_iter().next() {
            return Err(e);
        }
        match found {
            Some((info, source)) => Ok(Dataset {
                info,
                source,
                faults: sink.faults,
            }),
            None => Err(DatasetError::file(path, "could not be indexed")),
        }
    }

    /// What the dataset holds.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// Recoverable faults found while indexing (before streaming).
    pub fn faults(&self) -> &FaultLog {
        &self.faults
    }

    /// Starts a time-ordered stream of all measurements (each call starts from the beginning).
    pub fn measurements(&self) -> Result<Measurements, DatasetError> {
        let faults = Arc::new(Mutex::new(FaultLog::default()));
        let inner = match &self.source {
            Source::Images { jobs, sizes, imu } => {
                let imu = imu.as_deref().map(csv::ImuCsv::open).transpose()?;
                let worker = ImageWorker::spawn(
                    self.info.root.clone(),
                    jobs.clone(),
                    sizes.clone(),
                    faults.clone(),
                );
                Inner::Images(ImageImuMerge::new(imu, worker, faults.clone()))
            }
            Source::Features { cams, imu } => Inner::Features(stream::FeatureMerge::open(
                imu.as_deref(),
                cams,
                faults.clone(),
            )?),
            Source::Mcap(plan) => Inner::Mcap(ros::McapStream::start(plan.clone(), faults.clone())),
        };
        Ok(Measurements {
            inner,
            faults,
            done: false,
        })
    }
}

/// Reads the whole dataset like a linter: every CSV line, every referenced image file, image
/// sizes on a sample, time order; collects every problem instead of stopping at the first.
pub fn validate(path: &Path, opts: &OpenOptions) -> Report {
    let mut sink = Sink::new(false);
    let found = scan(path, opts, &mut sink);
    let images = match found.as_ref().map(|(_, s)| s) {
        Some(Source::Images { jobs, .. }) => jobs.iter().flat_map(|j| j.files.clone()).collect(),
        _ => Vec::new(),
    };
    Report {
        info: found.map(|(i, _)| i),
        images,
        errors: sink.errors,
        errors_omitted: sink.errors_omitted,
        faults: sink.faults,
    }
}

enum Inner {
    Images(ImageImuMerge),
    Features(stream::FeatureMerge),
    Mcap(ros::McapStream),
}

/// The time-ordered stream of a dataset. After an error it ends.
pub struct Measurements {
    inner: Inner,
    faults: Arc<Mutex<FaultLog>>,
    done: bool,
}

impl Measurements {
    /// Counts of the recoverable faults met so far (items skipped).
    pub fn fault_counts(&self) -> BTreeMap<FaultKind, u64> {
        lock(&self.faults).counts().clone()
    }

    /// The first recoverable faults met so far, as one line each (file and line, or topic and
    /// message index).
    pub fn warnings(&self) -> Vec<String> {
        lock(&self.faults)
            .first()
            .iter()
            .map(|f| format!("{}: {}", f.kind, f.error))
            .collect()
    }
}

impl Iterator for Measurements {
    type Item = Result<Measurement, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let item = match &mut self.inner {
            Inner::Images(m) => m.next_item(),
            Inner::Features(m) => m.next_item(),
            Inner::Mcap(m) => m.next_item(),
        };
        if !matches!(item, Some(Ok(_))) {
            self.done = true;
        }
        item
    }
}

/// The loaded calibration and the files it came from; on a load error, reports it to `sink` and
/// returns no rig and no files.
fn rig_or_report(
    loaded: Result<Rig, calib::CalibError>,
    files: Vec<PathBuf>,
    sink: &mut Sink,
) -> (Option<Rig>, Vec<PathBuf>) {
    match loaded {
        Ok(r) => (Some(r), files),
        Err(e) => {
            sink.error(e.into());
            (None, Vec::new())
        }
    }
}

fn stream_scan(
    root: &Path,
    have_rig: bool,
    lint: bool,
    sink: &mut Sink,
) -> Option<(DatasetInfo, Source)> {
    let mut cams = Vec::new();
    let mut cameras = Vec::new();
    let mut stamps: Vec<i64> = Vec::new();
    for k in 0.. {
        let p = root.join(format!("cam{k}/features.csv"));
        if !p.is_file() {
            if k == 0 {
                sink.error(DatasetError::file(
                    &p,
                    "missing (a measurement stream needs cam0/features.csv)",
                ));
                return None;
            }
            break;
        }
        let s = stream::scan_features(&p, sink);
        if sink.stop() {
            return None;
        }
        if let Some(s) = s {
            cameras.push(CameraStream {
                name: format!("cam{k}"),
                frames: s.frames,
                image_size: None,
                observations: Some(s.observations),
            });
            stamps.extend(s.stamps);
        }
        cams.push(p);
    }
    let imu_path = root.join("imu0/data.csv");
    let imu = if imu_path.is_file() {
        csv::scan_imu(&imu_path, sink).map(|samples| ImuStream {
            name: "imu0".into(),
            samples,
        })
    } else {
        None
    };
    if sink.stop() {
        return None;
    }
    let gt = root.join("state_groundtruth_estimate0/data.csv");
    let ground_truth = gt.is_file().then_some(gt);
    if lint && let Some(g) = &ground_truth {
        csv::scan_numeric_rows(g, &[17, 8], sink);
    }
    let imucam = root.join("kalibr_imucam_chain.yaml");
    let imu_yaml = root.join("kalibr_imu_chain.yaml");
    let (rig, calib_files) = if imucam.is_file() {
        let imu_yaml = imu_yaml.is_file().then_some(imu_yaml);
        let loaded = calib::load_kalibr(&imucam, imu_yaml.as_deref());
        rig_or_report(
            loaded,
            [imucam.clone()].into_iter().chain(imu_yaml).collect(),
            sink,
        )
    } else {
        if !have_rig {
            sink.error(DatasetError::file(
                &imucam,
                "missing: a measurement stream needs its Kalibr calibration (or pass one)",
            ));
        }
        (None, Vec::new())
    };
    if sink.stop() {
        return None;
    }

    if let Some(rig) = &rig {
        if rig.cameras.len() < cams.len() {
            sink.error(DatasetError::file(
                &imucam,
                format!(
                    "calibrates {} camera(s), the stream has {}",
                    rig.cameras.len(),
                    cams.len()
                ),
            ));
        }
        for (c, cal) in cameras.iter_mut().zip(&rig.cameras) {
            c.image_size = Some((cal.width, cal.height));
        }
    }
    stamps.sort_unstable();
    stamps.dedup();
    let mut frames = Span::default();
    stamps.iter().for_each(|&t| frames.push(t));
    let info = DatasetInfo {
        format: Format::Stream,
        root: root.to_path_buf(),
        rig,
        calib_files,
        ground_truth,
        cameras,
        frames,
        imu: imu.clone(),
        topics: Vec::new(),
    };
    let source = Source::Features {
        cams,
        imu: imu.map(|_| imu_path),
    };
    Some((info, source))
}
