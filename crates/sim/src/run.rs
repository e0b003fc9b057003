//! The `rootvio simulate` pipeline: trajectory → spline → scene → IMU / features / images →
//! EuRoC, KITTI or measurement-stream folder, or a ROS 2 MCAP recording. Everything is written
//! while it is generated (IMU rows and feature rows line by line, images by parallel workers each
//! encoding and writing its own PNG, MCAP images rendered in parallel a few frames at a time and
//! written in time order), so memory stays bounded by the thread count, not by the sequence length.

use crate::SimError;
use crate::features::{FeatureConfig, FeatureSim};
use crate::imu_gen::{ImuGenerator, ImuRow};
use crate::render::{CameraLut, Shot, encode_png, render};
use crate::rigs::{EUROC_NOISE, euroc_rig, kitti_rig, r_flu_cam};
use crate::scene::{Scene, room_around, street_along};
use crate::{paths, texture::hash3};
use calib::Rig;
use geometry::SE3;
use geometry::spline::{FitStats, SplineSE3};
use imu::ImuNoise;
use nalgebra::Vector3;
use rayon::prelude::*;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use trajectory::{NavStateRecord, StampedPose, Trajectory};

/// `NAMES`, `name()` and `FromStr` for a unit enum: the one spelling of each choice, which the
/// command line parses and prints (`--format euroc`, `--scene auto`, …).
macro_rules! named_choices {
    ($t:ident, $what:literal { $($v:ident => $n:literal),* $(,)? }) => {
        impl $t {
            /// The names [`FromStr`](std::str::FromStr) accepts, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($n),*];
            /// The name of this value (what `FromStr` reads back).
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$v => $n,)*
                }
            }
        }
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($n => Ok(Self::$v),)*
                    _ => Err(format!(
                        "unknown {} '{s}' (one of: {})",
                        $what,
                        Self::NAMES.join(", ")
                    )),
                }
            }
        }
    };
}

named_choices!(OutputFormat, "output format" { Euroc => "euroc", Kitti => "kitti", Stream => "stream", Mcap => "mcap" });
named_choices!(Builtin, "built-in trajectory" { Room => "room", Street => "street" });
named_choices!(SceneKind, "scene" { Auto => "auto", Room => "room", Street => "street" });
named_choices!(InputFrame, "input frame" { Auto => "auto", Body => "body", KittiCamera => "kitti-camera" });
named_choices!(NoisePreset, "noise preset" { Euroc => "euroc", Sim => "sim" });

/// Output layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputFormat {
    /// EuRoC / ASL `mav0/` folder with rendered images.
    Euroc,
    /// KITTI odometry `sequences/00`, `poses/00.txt` with rendered images.
    Kitti,
    /// Measurement stream (IMU + feature tracks, `../shared/data/streams` layout).
    Stream,
    /// ROS 2 recording: a rosbag2 folder with `<folder>_0.mcap` (`sensor_msgs/msg/Image` mono8
    /// on `/camN/image_raw`, `sensor_msgs/msg/Imu` on `/imu0`, CDR), `metadata.yaml`, and the
    /// Kalibr calibration and EuRoC ground truth beside it (where the MCAP reader finds them).
    Mcap,
}

/// Built-in procedural trajectories.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Builtin {
    /// Drone flight in a room (EuRoC-like).
    Room,
    /// Car drive along streets (KITTI-like).
    Street,
}

/// Scene to build around a trajectory read from a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    /// Room if the path spans less than 60 m horizontally, else street.
    Auto,
    /// An enclosing room.
    Room,
    /// Road and facades along the path.
    Street,
}

/// What the poses of a trajectory file describe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputFrame {
    /// KITTI camera poses if the header says "x right, y down, z forward", else body poses.
    Auto,
    /// `T_w_i` of the IMU/body in a z-up world.
    Body,
    /// KITTI ground truth: left camera in the first left-camera frame (x right, y down, z forward).
    KittiCamera,
}

/// IMU noise preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoisePreset {
    /// EuRoC ADIS16448 densities.
    Euroc,
    /// Seed 000 Table II (OpenVINS simulator defaults).
    Sim,
}

/// Everything `simulate` needs.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Output layout.
    pub format: OutputFormat,
    /// Trajectory file (TUM, EuRoC csv, OpenVINS, KITTI); `None` → built-in.
    pub trajectory: Option<PathBuf>,
    /// Built-in trajectory (default: room for EuRoC/stream, street for KITTI).
    pub builtin: Option<Builtin>,
    /// Scene around a file trajectory.
    pub scene: SceneKind,
    /// Meaning of the file's poses.
    pub input_frame: InputFrame,
    /// Render images (implied by EuRoC, KITTI and MCAP, which are image datasets).
    pub render: bool,
    /// Seconds to simulate (default: built-in 60 s room / 120 s street; file: all of it).
    pub duration_s: Option<f64>,
    /// Seed of every random stream.
    pub seed: u64,
    /// IMU rate, Hz (default 200 EuRoC and MCAP, 400 stream, 100 KITTI).
    pub imu_rate_hz: Option<f64>,
    /// Camera rate, Hz (default 20 EuRoC and MCAP, 10 stream and KITTI).
    pub cam_rate_hz: Option<f64>,
    /// IMU noise preset (default EuRoC for EuRoC and MCAP output, else seed 000 Table II).
    pub noise: Option<NoisePreset>,
    /// Rig to simulate instead of the format's default (its IMU noise/rate, if any, win).
    pub rig: Option<Rig>,
    /// Only cam0.
    pub mono: bool,
    /// Feature simulation parameters (stream).
    pub features: FeatureConfig,
    /// Image sensor noise std, grey levels.
    pub image_noise: f32,
    /// Relative amplitude of the slow exposure changes.
    pub exposure_amplitude: f32,
}

impl SimConfig {
    /// Defaults for a format.
    pub fn new(format: OutputFormat) -> Self {
        Self {
            format,
            trajectory: None,
            builtin: None,
            scene: SceneKind::Auto,
            input_frame: InputFrame::Auto,
            render: format != OutputFormat::Stream,
            duration_s: None,
            seed: 0,
            imu_rate_hz: None,
            cam_rate_hz: None,
            noise: None,
            rig: None,
            mono: false,
            features: FeatureConfig::default(),
            image_noise: 1.5,
            exposure_amplitude: 0.12,
        }
    }
}

/// What was written.
#[derive(Clone, Debug, Default)]
pub struct SimReport {
    /// Simulated span, s.
    pub duration_s: f64,
    /// Path length of the body, m.
    pub length_m: f64,
    /// Camera frames.
    pub frames: usize,
    /// Images rendered.
    pub images: usize,
    /// IMU rows.
    pub imu_rows: usize,
    /// Landmarks in the map (stream).
    pub landmarks: usize,
    /// Feature observations (stream).
    pub observations: usize,
    /// Deviation of the spline from the input poses.
    pub fit: FitStats,
    /// Wall-clock time spent rendering and writing images, s.
    pub render_s: f64,
    /// Bytes written.
    pub bytes: u64,
}

/// Progress callback: (done, total) images.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SimError + '_ {
    move |e| SimError::Io {
        path: path.to_path_buf(),
        source: e,
    }
}

fn create(path: &Path) -> Result<BufWriter<File>, SimError> {
    if let Some(d) = path.parent() {
        fs::create_dir_all(d).map_err(io_err(d))?;
    }
    Ok(BufWriter::new(File::create(path).map_err(io_err(path))?))
}

/// Time base of the built-in trajectories (1000 s: exact in ns and in f64 seconds).
const BUILTIN_T0_NS: i64 = 1_000_000_000_000;
/// Sensor height above the road for drives, m.
const CAR_HEIGHT: f64 = 1.65;

fn period_ns(rate_hz: f64, what: &str) -> Result<i64, SimError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1e5) {
        return Err(SimError::Invalid(format!(
            "{what} rate {rate_hz} Hz is not in (0, 100000]"
        )));
    }
    Ok((1e9 / rate_hz).round() as i64)
}

/// Whether a trajectory file's header declares KITTI camera axes.
fn header_says_kitti_camera(path: &Path) -> bool {
    let Ok(text) = fs::read_to_string(path) else {
        return false;
    };
    text.lines()
        .take_while(|l| l.starts_with('#'))
        .any(|l| l.contains("x right, y down, z forward"))
}

/// Reads trajectory samples `T_w_i` from a file.
fn load_samples(cfg: &SimConfig, path: &Path, rig: &Rig) -> Result<Vec<(i64, SE3<f64>)>, SimError> {
    let traj = trajectory::read_auto(path).map_err(|e| match e {
        trajectory::TrajectoryError::NoKittiTimes { path, looked } => SimError::Input(format!(
            "{}: KITTI poses carry no time stamps and no times file was found (looked for \
             {looked}); put the times file (one time in seconds per pose) in one of these places \
             or convert the trajectory to TUM",
            path.display()
        )),
        e => SimError::Input(e.to_string()),
    })?;
    if traj.poses.len() < 4 {
        return Err(SimError::Input(format!(
            "{}: {} poses, need at least 4 to fit a spline",
            path.display(),
            traj.poses.len()
        )));
    }
    check_continuity(path, &traj.poses)?;
    let kitti = match cfg.input_frame {
        InputFrame::KittiCamera => true,
        InputFrame::Body => false,
        InputFrame::Auto => header_says_kitti_camera(path),
    };
    let t_c_i = rig.cameras[0].t_i_c.inverse();
    Ok(traj
        .poses
        .iter()
        .map(|p| {
            if kitti {
                // World z up: x = KITTI z (forward), y = −KITTI x, z = −KITTI y, lifted so
                // that the road is z = 0; then cam0 → IMU.
                let r_w_k = SE3::new(r_flu_cam(), Vector3::new(0.0, 0.0, CAR_HEIGHT));
                (p.t_ns, r_w_k * p.pose * t_c_i)
            } else {
                (p.t_ns, p.pose)
            }
        })
        .collect())
}

/// A time gap is refused when longer than this many median sample periods...
const GAP_PERIODS: i64 = 10;
/// ... and longer than this, ns (TUM-VI's motion capture drops out for up to 1.1 s, which the
/// spline bridges).
const GAP_MIN_NS: i64 = 2_000_000_000;
/// Fastest speed between consecutive samples, m/s.
const MAX_SPEED: f64 = 100.0;
/// A rotation between consecutive samples over this, rad (90°), ...
const MAX_ROTATION_STEP: f64 = std::f64::consts::FRAC_PI_2;
/// ... is refused when faster than this, rad/s (TUM-VI turns 130° across a 1.1 s dropout).
const MAX_ROTATION_RATE: f64 = 10.0;

/// Refuses a trajectory with a time gap (over [`GAP_PERIODS`] median periods and over
/// [`GAP_MIN_NS`]), a position jump faster than [`MAX_SPEED`] or a rotation jump over
/// [`MAX_ROTATION_STEP`] at over [`MAX_ROTATION_RATE`] between consecutive samples: a spline through them would invent the
/// motion. The error names the file, the line (or pose number) and time of the later sample.
fn check_continuity(path: &Path, poses: &[StampedPose]) -> Result<(), SimError> {
    if poses.len() < 2 {
        return Ok(());
    }
    let mut d: Vec<i64> = poses.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
    d.sort_unstable();
    let median = d[d.len() / 2];
    let gap_limit = (median.saturating_mul(GAP_PERIODS)).max(GAP_MIN_NS);
    let lines = data_lines(path, poses.len());
    for (i, w) in poses.windows(2).enumerate() {
        let (a, b) = (&w[0], &w[1]);
        let dt = b.t_ns - a.t_ns;
        let dt_s = dt as f64 * 1e-9;
        let dist = (b.pose.t - a.pose.t).norm();
        let rot = (a.pose.r.inverse() * b.pose.r).angle();
        let problem = if dt > gap_limit {
            Some(format!(
                "time gap of {dt_s:.3} s after the previous pose (median period {:.4} s)",
                median as f64 * 1e-9
            ))
        } else if dist > MAX_SPEED * dt_s {
            Some(format!(
                "position jumps {dist:.3} m in {dt_s:.4} s ({:.0} m/s, more than {MAX_SPEED} m/s)",
                dist / dt_s
            ))
        } else if rot > MAX_ROTATION_STEP && rot > MAX_ROTATION_RATE * dt_s {
            Some(format!(
                "orientation jumps {:.1}° in {dt_s:.4} s ({:.0}°/s)",
                rot.to_degrees(),
                (rot / dt_s).to_degrees()
            ))
        } else {
            None
        };
        if let Some(p) = problem {
            let at = match &lines {
                Some(l) => format!("{}:{}", path.display(), l[i + 1]),
                None => format!("{}: pose {}", path.display(), i + 2),
            };
            return Err(SimError::Input(format!(
                "{at}: t = {:.6} s: {p}; split the trajectory or fill the gap",
                b.t_ns as f64 * 1e-9
            )));
        }
    }
    Ok(())
}

/// The 1-based line numbers of the data lines of a pose file (not empty, not a `#` comment),
/// when there is exactly one per pose (else `None`: the error names the pose number).
fn data_lines(path: &Path, n: usize) -> Option<Vec<usize>> {
    let text = fs::read_to_string(path).ok()?;
    let lines: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| {
            let l = l.trim_start();
            !l.is_empty() && !l.starts_with('#')
        })
        .map(|(i, _)| i + 1)
        .collect();
    (lines.len() == n).then_some(lines)
}

fn median_spacing_ns(s: &[(i64, SE3<f64>)]) -> i64 {
    let mut d: Vec<i64> = s.windows(2).map(|w| w[1].0 - w[0].0).collect();
    d.sort_unstable();
    d[d.len() / 2]
}

/// Runs the simulation into `out` (created if needed).
pub fn simulate(
    cfg: &SimConfig,
    out: &Path,
    progress: Progress<'_>,
) -> Result<SimReport, SimError> {
    let f = cfg.format;
    let builtin = cfg.builtin.unwrap_or(if f == OutputFormat::Kitti {
        Builtin::Street
    } else {
        Builtin::Room
    });
    let (rig, imu, cam_rate) = sim_rig(cfg, builtin)?;
    if f == OutputFormat::Stream && cfg.render {
        return Err(SimError::Invalid(
            "--render applies to the euroc, kitti and mcap formats; a stream holds feature tracks"
                .into(),
        ));
    }
    let (dt_imu, dt_cam) = periods(f, imu.rate_hz, cam_rate)?;
    let (samples, t_start) = input_samples(cfg, builtin, &rig, dt_imu)?;
    let knot = median_spacing_ns(&samples).clamp(20_000_000, 100_000_000);
    let spline =
        SplineSE3::fit(&samples, knot).map_err(|e| SimError::Input(format!("spline fit: {e}")))?;
    let fit = spline.deviation(&samples);
    let t_span = time_span(cfg, builtin, spline.t_max_ns() - t_start)?;
    if t_span < dt_cam {
        return Err(SimError::Input(
            "the trajectory is shorter than one camera period".into(),
        ));
    }
    let n_imu = (t_span / dt_imu) as usize + 1;
    let n_frames = (t_span / dt_cam) as usize + 1;
    let frame_t = |k: usize| t_start + k as i64 * dt_cam;
    let (scene, length_m) = scene_along(cfg, builtin, &spline, t_start, t_span);
    let mut report = SimReport {
        duration_s: t_span as f64 * 1e-9,
        length_m,
        frames: n_frames,
        fit,
        ..SimReport::default()
    };
    fs::create_dir_all(out).map_err(io_err(out))?;
    let job = Job {
        cfg,
        rig: &rig,
        imu: &imu,
        scene: &scene,
        spline: &spline,
        timing: Timing {
            t_start,
            dt_imu,
            n_imu,
            n_frames,
            frame_t: &frame_t,
        },
        t_span,
        out,
    };
    match f {
        OutputFormat::Euroc => write_euroc(&job, progress, &mut report)?,
        OutputFormat::Kitti => write_kitti(&job, progress, &mut report)?,
        OutputFormat::Stream => write_stream(&job, &mut report)?,
        OutputFormat::Mcap => write_mcap(&job, progress, &mut report)?,
    }
    report.bytes = dir_size(out);
    Ok(report)
}

/// The rig simulated and its IMU, and the camera rate: the configured rig (or the EuRoC or
/// KITTI default), explicit rates and noise overriding its own.
fn sim_rig(cfg: &SimConfig, builtin: Builtin) -> Result<(Rig, calib::ImuCalib, f64), SimError> {
    let f = cfg.format;
    let noise_preset = cfg.noise.unwrap_or(match f {
        OutputFormat::Euroc | OutputFormat::Mcap => NoisePreset::Euroc,
        OutputFormat::Kitti | OutputFormat::Stream => NoisePreset::Sim,
    });
    let noise = match noise_preset {
        NoisePreset::Euroc => EUROC_NOISE,
        NoisePreset::Sim => ImuNoise::SIM_DEFAULT,
    };
    let (imu_default, cam_default) = match f {
        OutputFormat::Euroc | OutputFormat::Mcap => (200.0, 20.0),
        OutputFormat::Stream => (400.0, 10.0),
        OutputFormat::Kitti => (100.0, 10.0),
    };
    let cam_rate = cfg.cam_rate_hz.unwrap_or(cam_default);
    let mut rig = match &cfg.rig {
        Some(r) => r.clone(),
        None if f == OutputFormat::Kitti
            || (cfg.trajectory.is_none() && builtin == Builtin::Street) =>
        {
            kitti_rig(cam_rate, imu_default, noise)
        }
        None => euroc_rig(cam_rate, imu_default, noise),
    };
    if rig.cameras.is_empty() {
        return Err(SimError::Invalid("the rig has no camera".into()));
    }
    if cfg.mono {
        rig.cameras.truncate(1);
    }
    // Explicit flags override the rig's IMU.
    let mut imu = rig.imu.unwrap_or(calib::ImuCalib {
        noise,
        rate_hz: imu_default,
    });
    if let Some(r) = cfg.imu_rate_hz {
        imu.rate_hz = r;
    }
    if cfg.noise.is_some() || cfg.rig.is_none() {
        imu.noise = noise;
    }
    rig.imu = Some(imu);
    for c in &mut rig.cameras {
        c.rate_hz = Some(cam_rate);
    }
    if f == OutputFormat::Kitti && rig.cameras.len() == 2 {
        check_rectified(&rig)?;
    }
    Ok((rig, imu, cam_rate))
}

/// The IMU and camera periods, ns. The camera period must be a multiple of the IMU period,
/// except for KITTI (which has no IMU file).
fn periods(f: OutputFormat, imu_hz: f64, cam_hz: f64) -> Result<(i64, i64), SimError> {
    let dt_imu = period_ns(imu_hz, "IMU")?;
    let dt_cam = period_ns(cam_hz, "camera")?;
    if f != OutputFormat::Kitti && dt_cam % dt_imu != 0 {
        return Err(SimError::Invalid(format!(
            "camera period {dt_cam} ns is not a multiple of the IMU period {dt_imu} ns (choose rates such as 200/20 or 400/10 Hz)"
        )));
    }
    Ok((dt_imu, dt_cam))
}

/// Time-stamped poses (ns, T_w_b) the spline is fitted to.
type Samples = Vec<(i64, SE3<f64>)>;

/// The input poses (the trajectory file's, or the built-in path's) and the first IMU time on
/// the IMU period grid.
fn input_samples(
    cfg: &SimConfig,
    builtin: Builtin,
    rig: &Rig,
    dt_imu: i64,
) -> Result<(Samples, i64), SimError> {
    Ok(match &cfg.trajectory {
        Some(p) => {
            let s = load_samples(cfg, p, rig)?;
            let t0 = s[0].0.div_euclid(dt_imu) * dt_imu
                + if s[0].0.rem_euclid(dt_imu) == 0 {
                    0
                } else {
                    dt_imu
                };
            (s, t0)
        }
        None => {
            let d = cfg.duration_s.unwrap_or(if builtin == Builtin::Room {
                60.0
            } else {
                120.0
            });
            if !(d.is_finite() && d > 0.0 && d < 1e6) {
                return Err(SimError::Invalid(format!(
                    "duration {d} s must be positive and below 1e6 s (11.6 days)"
                )));
            }
            let s = match builtin {
                Builtin::Room => {
                    paths::room_flight(BUILTIN_T0_NS, d, cfg.seed, &rig.cameras[0].t_i_c)
                }
                Builtin::Street => paths::street_drive(BUILTIN_T0_NS, d, cfg.seed, CAR_HEIGHT),
            };
            (s, BUILTIN_T0_NS)
        }
    })
}

/// The simulated time span, ns: `--duration` (positive) within the `t_avail` the spline
/// covers, else all of a trajectory file or the built-in default (60 s room, 120 s street).
fn time_span(cfg: &SimConfig, builtin: Builtin, t_avail: i64) -> Result<i64, SimError> {
    Ok(match cfg.duration_s {
        Some(d) if cfg.trajectory.is_some() => {
            if !(d.is_finite() && d > 0.0) {
                return Err(SimError::Invalid(format!("duration {d} s is not positive")));
            }
            ((d * 1e9) as i64).min(t_avail)
        }
        Some(d) => ((d * 1e9) as i64).min(t_avail),
        None if cfg.trajectory.is_some() => t_avail,
        None => t_avail.min(if builtin == Builtin::Room {
            60_000_000_000
        } else {
            120_000_000_000
        }),
    })
}

/// The scene around the simulated part of the spline (a street when asked, or for a built-in
/// street drive, or for a trajectory file spanning over 60 m; else a room), and the path
/// length, m.
fn scene_along(
    cfg: &SimConfig,
    builtin: Builtin,
    spline: &SplineSE3,
    t_start: i64,
    t_span: i64,
) -> (Scene, f64) {
    let path: Vec<Vector3<f64>> = (0..=(t_span / 100_000_000))
        .map(|k| spline.pose(t_start + k * 100_000_000).t)
        .collect();
    let street = match (&cfg.trajectory, cfg.scene) {
        (_, SceneKind::Street) => true,
        (_, SceneKind::Room) => false,
        (None, SceneKind::Auto) => builtin == Builtin::Street,
        (Some(_), SceneKind::Auto) => {
            let (mut lo, mut hi) = (
                Vector3::repeat(f64::INFINITY),
                Vector3::repeat(f64::NEG_INFINITY),
            );
            for p in &path {
                lo = lo.inf(p);
                hi = hi.sup(p);
            }
            (hi.x - lo.x).max(hi.y - lo.y) > 60.0
        }
    };
    let scene = if street {
        street_along(&path, CAR_HEIGHT, cfg.seed)
    } else {
        room_around(&path, 1.3, cfg.seed)
    };
    let length_m = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    (scene, length_m)
}

/// What every output writer needs.
struct Job<'a> {
    cfg: &'a SimConfig,
    rig: &'a Rig,
    imu: &'a calib::ImuCalib,
    scene: &'a Scene,
    spline: &'a SplineSE3,
    timing: Timing<'a>,
    /// Simulated time span, ns.
    t_span: i64,
    out: &'a Path,
}

/// EuRoC: IMU and ground truth csvs, sensor.yaml files, camera indices and rendered images.
fn write_euroc(
    job: &Job<'_>,
    progress: Progress<'_>,
    report: &mut SimReport,
) -> Result<(), SimError> {
    let Timing {
        t_start,
        dt_imu,
        n_imu,
        n_frames,
        frame_t,
    } = job.timing;
    let (rig, imu) = (job.rig, job.imu);
    let mav = job.out.join("mav0");
    write_imu_and_gt(
        job.spline,
        imu,
        t_start,
        dt_imu,
        n_imu,
        job.cfg.seed,
        &mav,
        None,
        9,
        9,
    )?;
    report.imu_rows = n_imu;
    write_euroc_meta(rig, imu, &mav)?;
    let files: Vec<Vec<PathBuf>> = rig
        .cameras
        .iter()
        .map(|c| {
            let dir = mav.join(&c.label);
            let mut w = create(&dir.join("data.csv"))?;
            let p = dir.join("data.csv");
            writeln!(w, "#timestamp [ns],filename").map_err(io_err(&p))?;
            let v = (0..n_frames)
                .map(|k| {
                    writeln!(w, "{t},{t}.png", t = frame_t(k)).map_err(io_err(&p))?;
                    Ok(dir.join("data").join(format!("{}.png", frame_t(k))))
                })
                .collect::<Result<Vec<_>, SimError>>()?;
            w.flush().map_err(io_err(&p))?;
            fs::create_dir_all(dir.join("data")).map_err(io_err(&dir))?;
            Ok(v)
        })
        .collect::<Result<_, SimError>>()?;
    render_all(
        job.cfg, rig, job.scene, job.spline, n_frames, frame_t, t_start, &files, progress, report,
    )
}

/// KITTI: times, calib.txt, poses and rendered images.
fn write_kitti(
    job: &Job<'_>,
    progress: Progress<'_>,
    report: &mut SimReport,
) -> Result<(), SimError> {
    let Timing {
        t_start,
        n_frames,
        frame_t,
        ..
    } = job.timing;
    let rig = job.rig;
    let seq = job.out.join("sequences").join("00");
    write_kitti_meta(
        rig,
        job.spline,
        &seq,
        &job.out.join("poses"),
        n_frames,
        frame_t,
    )?;
    let files: Vec<Vec<PathBuf>> = (0..rig.cameras.len())
        .map(|ci| {
            let dir = seq.join(format!("image_{ci}"));
            fs::create_dir_all(&dir).map_err(io_err(&dir))?;
            Ok((0..n_frames)
                .map(|k| dir.join(format!("{k:06}.png")))
                .collect())
        })
        .collect::<Result<_, SimError>>()?;
    render_all(
        job.cfg, rig, job.scene, job.spline, n_frames, frame_t, t_start, &files, progress, report,
    )
}

/// A measurement stream: IMU and ground truth, Kalibr calibration, landmarks and feature tracks.
fn write_stream(job: &Job<'_>, report: &mut SimReport) -> Result<(), SimError> {
    let Timing {
        t_start,
        dt_imu,
        n_imu,
        n_frames,
        frame_t,
    } = job.timing;
    let (cfg, rig, out) = (job.cfg, job.rig, job.out);
    let frames: Vec<i64> = (0..n_frames).map(frame_t).collect();
    write_imu_and_gt(
        job.spline,
        job.imu,
        t_start,
        dt_imu,
        n_imu,
        cfg.seed,
        out,
        Some(&frames),
        7,
        6,
    )?;
    report.imu_rows = n_imu;
    calib::write_kalibr(
        rig,
        &out.join("kalibr_imucam_chain.yaml"),
        &out.join("kalibr_imu_chain.yaml"),
    )
    .map_err(|e| SimError::Output(e.to_string()))?;
    let (lm, obs) = write_features(
        cfg, rig, job.scene, job.spline, &frames, t_start, job.t_span, out,
    )?;
    report.landmarks = lm;
    report.observations = obs;
    Ok(())
}

/// KITTI's calib.txt describes rectified cameras: cam1 = cam0 shifted along its x axis with the
/// same pinhole, undistorted intrinsics.
fn check_rectified(rig: &Rig) -> Result<(), SimError> {
    let (c0, c1) = (&rig.cameras[0], &rig.cameras[1]);
    let rel = c0.t_i_c.inverse() * c1.t_i_c;
    let p0 = c0.camera.params();
    let ok = rel.r.log().norm() < 1e-9
        && rel.t.y.abs() < 1e-9
        && rel.t.z.abs() < 1e-9
        && c0.camera.kind() == camera::CameraModelKind::PinholeRadtan
        && p0 == c1.camera.params()
        && p0[4..].iter().all(|&d| d == 0.0);
    if ok {
        Ok(())
    } else {
        Err(SimError::Invalid("KITTI output needs a rectified stereo rig (same undistorted pinhole, cam1 offset along cam0's x axis)".into()))
    }
}

/// Writes imu0/data.csv and the ground truth: every IMU row (EuRoC) or the first IMU row and
/// the camera frames (`frames`, stream layout). Decimals: gyro `dg`, accel `da`.
#[allow(clippy::too_many_arguments)]
fn write_imu_and_gt(
    spline: &SplineSE3,
    imu: &calib::ImuCalib,
    t_start: i64,
    dt_imu: i64,
    n_imu: usize,
    seed: u64,
    root: &Path,
    frames: Option<&[i64]>,
    dg: usize,
    da: usize,
) -> Result<(), SimError> {
    let p = root.join("imu0").join("data.csv");
    let mut w = create(&p)?;
    let e = io_err(&p);
    writeln!(w, "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]").map_err(&e)?;
    let mut gt = Vec::new();
    let mut next_frame = 0;
    for (k, row) in ImuGenerator::new(spline, imu.noise, t_start, dt_imu, n_imu, seed).enumerate() {
        let s = &row.sample;
        writeln!(
            w,
            "{},{:.dg$},{:.dg$},{:.dg$},{:.da$},{:.da$},{:.da$}",
            s.t_ns, s.gyro.x, s.gyro.y, s.gyro.z, s.accel.x, s.accel.y, s.accel.z
        )
        .map_err(&e)?;
        let keep = match frames {
            None => true,
            Some(fr) => {
                while next_frame < fr.len() && fr[next_frame] < s.t_ns {
                    next_frame += 1;
                }
                k == 0 || (next_frame < fr.len() && fr[next_frame] == s.t_ns)
            }
        };
        if keep {
            gt.push(true_state(spline, &row));
        }
    }
    w.flush().map_err(&e)?;
    let gp = root.join("state_groundtruth_estimate0").join("data.csv");
    fs::create_dir_all(root.join("state_groundtruth_estimate0")).map_err(io_err(root))?;
    trajectory::write_euroc_states(&gp, &gt).map_err(|e| SimError::Output(e.to_string()))
}

/// The true navigation state at an IMU row: spline pose and velocity, the row's biases.
fn true_state(spline: &SplineSE3, row: &ImuRow) -> NavStateRecord {
    let t = row.sample.t_ns;
    NavStateRecord {
        t_ns: t,
        pose: spline.pose(t),
        vel: spline.velocity_world(t),
        bias_gyro: row.bias_gyro,
        bias_accel: row.bias_accel,
    }
}

fn write_text(path: &Path, text: &str) -> Result<(), SimError> {
    let mut w = create(path)?;
    w.write_all(text.as_bytes()).map_err(io_err(path))?;
    w.flush().map_err(io_err(path))
}

fn write_euroc_meta(rig: &Rig, imu: &calib::ImuCalib, mav: &Path) -> Result<(), SimError> {
    let ce = |e: calib::CalibError| SimError::Output(e.to_string());
    for c in &rig.cameras {
        fs::create_dir_all(mav.join(&c.label)).map_err(io_err(mav))?;
        calib::write_euroc_sensor_yaml(c, &mav.join(&c.label).join("sensor.yaml")).map_err(ce)?;
    }
    calib::write_euroc_imu_sensor_yaml(imu, &mav.join("imu0").join("sensor.yaml")).map_err(ce)?;
    write_text(
        &mav.join("state_groundtruth_estimate0").join("sensor.yaml"),
        "%YAML:1.0\nsensor_type: visual-inertial\ncomment: simulated ground truth (rootvio simulate), IMU frame\n\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\n",
    )?;
    write_text(
        &mav.join("body.yaml"),
        "%YAML:1.0\ncomment: rootvio simulated MAV (body = IMU)\n",
    )
}

fn write_kitti_meta(
    rig: &Rig,
    spline: &SplineSE3,
    seq: &Path,
    poses_dir: &Path,
    n_frames: usize,
    frame_t: &dyn Fn(usize) -> i64,
) -> Result<(), SimError> {
    let p = rig.cameras[0].camera.params();
    let mut calib = String::new();
    for (i, c) in rig.cameras.iter().enumerate() {
        // P_i = K [I | −b_i], b_i = position of cam i along cam0's x axis.
        let bx = (rig.cameras[0].t_i_c.inverse() * c.t_i_c).t.x;
        let row = [
            p[0],
            0.0,
            p[2],
            -p[0] * bx,
            0.0,
            p[1],
            p[3],
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        ];
        let s: Vec<String> = row.iter().map(|v| format!("{v:.12e}")).collect();
        calib.push_str(&format!("P{i}: {}\n", s.join(" ")));
    }
    write_text(&seq.join("calib.txt"), &calib)?;
    fs::create_dir_all(poses_dir).map_err(io_err(poses_dir))?;
    let t_i_c0 = rig.cameras[0].t_i_c;
    let t_start = frame_t(0);
    let first_inv = (spline.pose(t_start) * t_i_c0).inverse();
    let traj = Trajectory::from_poses(
        (0..n_frames)
            .map(|k| StampedPose {
                t_ns: frame_t(k) - t_start,
                pose: first_inv * spline.pose(frame_t(k) + rig.time_offset_ns) * t_i_c0,
            })
            .collect(),
    );
    trajectory::write_kitti(
        &poses_dir.join("00.txt"),
        &traj,
        Some(&seq.join("times.txt")),
    )
    .map_err(|e| SimError::Output(e.to_string()))
}

/// Slow, motion-independent exposure gain at time `t` seconds since the start.
fn exposure(t: f64, amp: f32, seed: u64) -> f32 {
    let ph = (seed % 1000) as f64 * 0.001 * std::f64::consts::TAU;
    let e = 0.8 * (std::f64::consts::TAU * t / 17.0 + ph).sin()
        + 0.2 * (std::f64::consts::TAU * t / 5.3).sin();
    1.0 + amp * e as f32
}

/// Renders image `ci` of frame `k` (deterministic: its noise is seeded by frame, camera and seed).
struct Renderer<'a> {
    cfg: &'a SimConfig,
    rig: &'a Rig,
    scene: &'a Scene,
    spline: &'a SplineSE3,
    luts: Vec<CameraLut>,
    t_start: i64,
}

impl<'a> Renderer<'a> {
    fn new(
        cfg: &'a SimConfig,
        rig: &'a Rig,
        scene: &'a Scene,
        spline: &'a SplineSE3,
        t_start: i64,
    ) -> Self {
        let luts = rig
            .cameras
            .par_iter()
            .map(|c| CameraLut::new(&c.camera, c.width as usize, c.height as usize))
            .collect();
        Renderer {
            cfg,
            rig,
            scene,
            spline,
            luts,
            t_start,
        }
    }

    /// Row-major 8-bit pixels of camera `ci` at frame `k`, stamped `t`.
    fn image(&self, k: usize, ci: usize, t: i64) -> Vec<u8> {
        let (cfg, rig) = (self.cfg, self.rig);
        let cam = &rig.cameras[ci];
        let t_w_c = self.spline.pose(t + rig.time_offset_ns) * cam.t_i_c;
        let lut = &self.luts[ci];
        let shot = Shot {
            exposure: exposure(
                (t - self.t_start) as f64 * 1e-9,
                cfg.exposure_amplitude,
                cfg.seed,
            ) * (1.0 - 0.03 * ci as f32),
            noise_std: cfg.image_noise,
            noise_seed: hash3(
                k as i32,
                ci as i32,
                cfg.seed as u32 ^ (cfg.seed >> 32) as u32,
            ),
        };
        let mut img = vec![0u8; lut.width * lut.height];
        render(self.scene, lut, &t_w_c, &shot, &mut img);
        img
    }
}

#[allow(clippy::too_many_arguments)]
fn render_all(
    cfg: &SimConfig,
    rig: &Rig,
    scene: &Scene,
    spline: &SplineSE3,
    n_frames: usize,
    frame_t: &(dyn Fn(usize) -> i64 + Sync),
    t_start: i64,
    files: &[Vec<PathBuf>],
    progress: Progress<'_>,
    report: &mut SimReport,
) -> Result<(), SimError> {
    let t0 = std::time::Instant::now();
    let renderer = Renderer::new(cfg, rig, scene, spline, t_start);
    let nc = rig.cameras.len();
    let total = n_frames * nc;
    let done = AtomicUsize::new(0);
    (0..total).into_par_iter().try_for_each(|j| {
        let (k, ci) = (j / nc, j % nc);
        let img = renderer.image(k, ci, frame_t(k));
        let lut = &renderer.luts[ci];
        let png = encode_png(lut.width, lut.height, &img)
            .map_err(|e| SimError::Output(format!("PNG encoding: {e}")))?;
        let path = &files[ci][k];
        fs::write(path, png).map_err(io_err(path))?;
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(d, total);
        Ok::<(), SimError>(())
    })?;
    report.images = total;
    report.render_s = t0.elapsed().as_secs_f64();
    Ok(())
}

/// The sample times of a run.
struct Timing<'a> {
    t_start: i64,
    dt_imu: i64,
    n_imu: usize,
    n_frames: usize,
    frame_t: &'a (dyn Fn(usize) -> i64 + Sync),
}

/// Frames rendered in parallel before they are written, per worker thread.
const MCAP_FRAMES_PER_THREAD: usize = 2;

/// Writes the rosbag2 folder of [`OutputFormat::Mcap`]: the MCAP with the IMU and the images in
/// time order (log time = publish time = `header.stamp`; on equal stamps the IMU first, then
/// cam0, cam1, …), its `metadata.yaml`, the Kalibr calibration and the EuRoC ground truth (every
/// IMU row). Images are rendered a batch of frames at a time, in parallel, then written.
fn write_mcap(
    job: &Job<'_>,
    progress: Progress<'_>,
    report: &mut SimReport,
) -> Result<(), SimError> {
    let t0 = std::time::Instant::now();
    let (cfg, rig, spline, timing, out) = (job.cfg, job.rig, job.spline, &job.timing, job.out);
    log_time(timing.t_start)?;
    let (mut w, cams, imu_ch) = mcap_writer(out, rig)?;
    let mut rows = ImuGenerator::new(
        spline,
        job.imu.noise,
        timing.t_start,
        timing.dt_imu,
        timing.n_imu,
        cfg.seed,
    )
    .peekable();
    let mut gt = Vec::with_capacity(timing.n_imu);
    let mut imu_until = |w: &mut datasets::Ros2McapWriter, t_max: i64| {
        while let Some(row) = rows.next_if(|r| r.sample.t_ns <= t_max) {
            let t = row.sample.t_ns;
            w.write_imu(imu_ch, log_time(t)?, &row.sample)
                .map_err(mcap_err)?;
            gt.push(true_state(spline, &row));
        }
        Ok::<(), SimError>(())
    };
    let renderer = Renderer::new(cfg, rig, job.scene, spline, timing.t_start);
    let nc = rig.cameras.len();
    let total = timing.n_frames * nc;
    let batch = MCAP_FRAMES_PER_THREAD * rayon::current_num_threads().max(1);
    let done = AtomicUsize::new(0);
    for k0 in (0..timing.n_frames).step_by(batch) {
        let k1 = (k0 + batch).min(timing.n_frames);
        let images: Vec<Vec<u8>> = (k0 * nc..k1 * nc)
            .into_par_iter()
            .map(|j| {
                let img = renderer.image(j / nc, j % nc, (timing.frame_t)(j / nc));
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                img
            })
            .collect();
        for (j, img) in (k0 * nc..).zip(images) {
            let (k, ci) = (j / nc, j % nc);
            let t = (timing.frame_t)(k);
            if ci == 0 {
                imu_until(&mut w, t)?;
            }
            let c = &rig.cameras[ci];
            w.write_image_raw(
                cams[ci],
                log_time(t)?,
                t,
                c.width,
                c.height,
                "mono8",
                c.width,
                img,
            )
            .map_err(mcap_err)?;
        }
    }
    imu_until(&mut w, i64::MAX)?;
    w.write_rosbag2_metadata(&out.join("metadata.yaml"))
        .map_err(mcap_err)?;
    w.finish().map_err(mcap_err)?;
    report.imu_rows = gt.len();
    report.images = total;
    report.render_s = t0.elapsed().as_secs_f64();
    write_mcap_sidecars(rig, out, &gt)
}

fn mcap_err(e: datasets::DatasetError) -> SimError {
    SimError::Output(e.to_string())
}

/// An MCAP log time: the stamp, which must not be negative.
fn log_time(t: i64) -> Result<u64, SimError> {
    u64::try_from(t).map_err(|_| {
        SimError::Invalid(format!(
            "time {t} ns is before 1970: MCAP log times are unsigned (shift the trajectory's stamps)"
        ))
    })
}

/// Creates `out/NAME_0.mcap` (NAME: the folder's name) with one image topic per camera (the
/// topics the Kalibr file names, `/camN/image_raw`) and `/imu0`: (writer, camera channels,
/// IMU channel).
fn mcap_writer(
    out: &Path,
    rig: &Rig,
) -> Result<(datasets::Ros2McapWriter, Vec<u16>, u16), SimError> {
    let name = out
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| !n.is_empty())
        .unwrap_or("rosbag2");
    let path = out.join(format!("{name}_0.mcap"));
    let mut w = datasets::Ros2McapWriter::create(&path).map_err(mcap_err)?;
    let mut cams = Vec::new();
    for (i, c) in rig.cameras.iter().enumerate() {
        let id = w
            .add_image_topic(&format!("/cam{i}/image_raw"))
            .map_err(mcap_err)?;
        w.set_frame_id(id, &c.label);
        cams.push(id);
    }
    let imu_ch = w.add_imu_topic("/imu0").map_err(mcap_err)?;
    w.set_frame_id(imu_ch, "imu0");
    Ok((w, cams, imu_ch))
}

/// The files beside the MCAP recording: the Kalibr calibration and the EuRoC ground truth.
fn write_mcap_sidecars(rig: &Rig, out: &Path, gt: &[NavStateRecord]) -> Result<(), SimError> {
    calib::write_kalibr(
        rig,
        &out.join(datasets::MCAP_CALIB_FILE),
        &out.join(datasets::MCAP_IMU_CALIB_FILE),
    )
    .map_err(|e| SimError::Output(e.to_string()))?;
    let gp = out.join(datasets::MCAP_GROUND_TRUTH_FILE);
    if let Some(d) = gp.parent() {
        fs::create_dir_all(d).map_err(io_err(d))?;
    }
    trajectory::write_euroc_states(&gp, gt).map_err(|e| SimError::Output(e.to_string()))
}

#[allow(clippy::too_many_arguments)]
fn write_features(
    cfg: &SimConfig,
    rig: &Rig,
    scene: &Scene,
    spline: &SplineSE3,
    frames: &[i64],
    t_start: i64,
    t_span: i64,
    out: &Path,
) -> Result<(usize, usize), SimError> {
    let mut sim = FeatureSim::new(&rig.cameras, scene, cfg.features, cfg.seed);
    // Map generation along the path every 0.25 s (OpenVINS).
    let mut t = t_start;
    while t <= t_start + t_span {
        sim.fill(&spline.pose(t + rig.time_offset_ns));
        t += 250_000_000;
    }
    let labels: Vec<&str> = rig.cameras.iter().map(|c| c.label.as_str()).collect();
    let out_err = |e: datasets::DatasetError| SimError::Output(e.to_string());
    let mut w = datasets::StreamWriter::create(out, &labels).map_err(out_err)?;
    let mut n_obs = 0;
    for &t in frames {
        let ff = sim.observe(t, &spline.pose(t + rig.time_offset_ns));
        n_obs += w.write_frame(&ff).map_err(out_err)?;
    }
    let lms: Vec<[f64; 3]> = sim.landmarks.iter().map(|p| [p.x, p.y, p.z]).collect();
    w.finish(&lms).map_err(out_err)?;
    Ok((sim.landmarks.len(), n_obs))
}

fn dir_size(p: &Path) -> u64 {
    let Ok(rd) = fs::read_dir(p) else {
        return 0;
    };
    rd.flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.len(),
            Err(_) => 0,
        })
        .sum()
}

#[cfg(test)]
mod choice_tests {
    use super::*;

    /// Every name reads back to the value that prints it, and nothing else is accepted.
    fn round_trip<T: std::str::FromStr<Err = String> + PartialEq + std::fmt::Debug + Copy>(
        names: &[&str],
        name: impl Fn(T) -> &'static str,
    ) {
        for n in names {
            let v: T = n.parse().unwrap();
            assert_eq!(name(v), *n);
        }
        let e = "nope".parse::<T>().unwrap_err();
        assert!(names.iter().all(|n| e.contains(n)), "{e}");
    }

    #[test]
    fn choice_names_round_trip() {
        round_trip(OutputFormat::NAMES, OutputFormat::name);
        round_trip(Builtin::NAMES, Builtin::name);
        round_trip(SceneKind::NAMES, SceneKind::name);
        round_trip(InputFrame::NAMES, InputFrame::name);
        round_trip(NoisePreset::NAMES, NoisePreset::name);
        assert_eq!(OutputFormat::NAMES.len(), 4);
        assert_eq!("kitti-camera".parse(), Ok(InputFrame::KittiCamera));
    }
}
