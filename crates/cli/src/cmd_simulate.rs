//! `rootvio simulate`: synthetic datasets with ground truth.
//!
//! `rootvio simulate [--trajectory FILE] --out DIR [--format euroc|kitti|stream|mcap] [--render]
//! [--duration S] [--seed N] ...`: without `--trajectory` a built-in procedural trajectory is
//! flown (a room flight for EuRoC/stream/MCAP, a street drive for KITTI). EuRoC, KITTI and MCAP
//! output are image datasets, so rendering is implied for them. MCAP output is a rosbag2 folder:
//! `DIR/<DIR name>_0.mcap` (ROS 2 `sensor_msgs/msg/Image` on `/camN/image_raw`,
//! `sensor_msgs/msg/Imu` on `/imu0`), `metadata.yaml`, and the Kalibr calibration and the
//! ground truth that `rootvio run`/`info` read beside the `.mcap`.

use crate::CliError;
use clap::Args;
use sim::{Builtin, InputFrame, NoisePreset, OutputFormat, SceneKind, SimConfig};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Trajectory to follow (TUM, EuRoC ground-truth csv, OpenVINS text, KITTI poses);
    /// default: a built-in procedural trajectory.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Output folder (for mcap: the rosbag2 folder holding `<name>_0.mcap`).
    #[arg(long)]
    pub out: PathBuf,
    /// Output layout (mcap: a rosbag2 folder with one .mcap, calibration and ground truth
    /// beside it).
    #[arg(long, value_parser = str::parse::<OutputFormat>, default_value = "euroc",
          value_name = "euroc|kitti|stream|mcap")]
    pub format: OutputFormat,
    /// Render images (implied by euroc, kitti and mcap; not available for stream).
    #[arg(long)]
    pub render: bool,
    /// Seconds to simulate (default: built-in 60 s room / 120 s street, file: all of it).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed of all random streams.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Built-in trajectory when no --trajectory is given (default: room, street for kitti).
    #[arg(long, value_parser = str::parse::<Builtin>, value_name = "room|street")]
    pub builtin: Option<Builtin>,
    /// Scene built around a file trajectory.
    #[arg(long, value_parser = str::parse::<SceneKind>, default_value = "auto",
          value_name = "auto|room|street")]
    pub scene: SceneKind,
    /// What the file's poses are: IMU/body in a z-up world, or KITTI camera poses (auto: from the header).
    #[arg(long, value_parser = str::parse::<InputFrame>, default_value = "auto",
          value_name = "auto|body|kitti-camera")]
    pub input_frame: InputFrame,
    /// IMU rate, Hz (default 200 euroc and mcap, 400 stream, 100 kitti).
    #[arg(long)]
    pub rate_imu: Option<f64>,
    /// Camera rate, Hz (default 20 euroc and mcap, 10 stream and kitti).
    #[arg(long)]
    pub rate_cam: Option<f64>,
    /// IMU noise: EuRoC ADIS16448 or seed 000 Table II (default euroc for euroc and mcap, sim otherwise).
    #[arg(long, value_parser = str::parse::<NoisePreset>, value_name = "euroc|sim")]
    pub noise: Option<NoisePreset>,
    /// Rig calibration to simulate instead of the default (Kalibr camchain-imucam YAML, or
    /// Basalt JSON, told by the `.json` name or `{` content).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Kalibr IMU YAML for --calib (noise densities and rate).
    #[arg(long, requires = "calib")]
    pub calib_imu: Option<PathBuf>,
    /// Only the first camera.
    #[arg(long)]
    pub mono: bool,
    /// Stream: at most this many features per camera and frame.
    #[arg(long, default_value_t = 100)]
    pub max_features: usize,
    /// Stream: pixel noise std, px.
    #[arg(long, default_value_t = 1.0)]
    pub pixel_noise: f64,
    /// Rendering: image sensor noise std, grey levels (0 disables).
    #[arg(long, default_value_t = 1.5)]
    pub image_noise: f32,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
    /// Replace the contents of an existing, non-empty `--out` folder (otherwise refused, so
    /// that no stale file of an earlier run is left beside the new ones).
    #[arg(long)]
    pub overwrite: bool,
}

/// Largest `--max-features` (features per camera and frame).
const MAX_FEATURES: usize = 10_000;

fn config(a: &SimulateArgs) -> Result<SimConfig, CliError> {
    let format = a.format;
    let mut c = SimConfig::new(format);
    c.trajectory = a.trajectory.clone();
    c.builtin = a.builtin;
    c.scene = a.scene;
    c.input_frame = a.input_frame;
    c.render = a.render || format != OutputFormat::Stream;
    c.duration_s = a.duration;
    c.seed = a.seed;
    c.imu_rate_hz = a.rate_imu;
    c.cam_rate_hz = a.rate_cam;
    c.noise = a.noise;
    if let Some(p) = &a.calib {
        c.rig = Some(calib::load_any(p, a.calib_imu.as_deref()).map_err(CliError::msg)?);
    }
    c.mono = a.mono;
    if a.max_features == 0 {
        return Err(CliError::Msg("--max-features must be at least 1".into()));
    }
    if a.max_features > MAX_FEATURES {
        return Err(CliError::Msg(format!(
            "--max-features {} must be at most {MAX_FEATURES}",
            a.max_features
        )));
    }
    c.features.max_per_cam = a.max_features;
    if !(a.pixel_noise.is_finite() && a.pixel_noise >= 0.0) {
        return Err(CliError::Msg(format!(
            "--pixel-noise {} must be ≥ 0",
            a.pixel_noise
        )));
    }
    c.features.pixel_sigma = a.pixel_noise;
    if !(a.image_noise.is_finite() && a.image_noise >= 0.0) {
        return Err(CliError::Msg(format!(
            "--image-noise {} must be ≥ 0",
            a.image_noise
        )));
    }
    c.image_noise = a.image_noise;
    Ok(c)
}

/// `--out` must be a missing or empty folder, or `--overwrite` empties it.
fn prepare_out(out: &std::path::Path, overwrite: bool) -> Result<(), CliError> {
    let msg = |m: String| CliError::Msg(format!("--out {}: {m}", out.display()));
    match std::fs::metadata(out) {
        Err(_) => Ok(()),
        Ok(m) if !m.is_dir() => Err(msg("exists and is not a folder".into())),
        Ok(_) => {
            let mut entries = std::fs::read_dir(out).map_err(|e| msg(e.to_string()))?;
            if entries.next().is_none() {
                return Ok(());
            }
            if !overwrite {
                return Err(msg(
                    "the folder is not empty; pass --overwrite to replace its contents".into(),
                ));
            }
            std::fs::remove_dir_all(out).map_err(|e| msg(format!("cannot clear it: {e}")))
        }
    }
}

pub fn execute(a: SimulateArgs) -> Result<(), CliError> {
    let cfg = config(&a)?;
    prepare_out(&a.out, a.overwrite)?;
    let bar = crate::progress::Bar::new(0, "rendering", "images", !a.quiet);
    let progress = |done: usize, total: usize| {
        // called from the render threads
        bar.set_total(total as u64);
        bar.set(done as u64);
    };
    let r = sim::simulate(&cfg, &a.out, &progress).map_err(CliError::msg)?;
    bar.finish();
    // the summary goes to stdout even with --quiet (which silences progress only)
    {
        outln!(
            "wrote {} ({:?}): {:.1} s, {:.1} m path, {} frames, {} images, {} IMU rows, {} landmarks, {} observations, {:.1} MB",
            a.out.display(),
            a.format,
            r.duration_s,
            r.length_m,
            r.frames,
            r.images,
            r.imu_rows,
            r.landmarks,
            r.observations,
            r.bytes as f64 / 1e6
        );
        if a.trajectory.is_some() {
            // how closely the simulated (spline) motion follows the file's poses
            outln!(
                "spline vs input trajectory: position max {:.2} mm rms {:.2} mm, rotation max {:.3} deg",
                r.fit.pos_max * 1e3,
                r.fit.pos_rms * 1e3,
                r.fit.rot_max.to_degrees()
            );
        }
        if r.images > 0 {
            outln!(
                "rendering: {:.1} s, {:.1} images/s",
                r.render_s,
                r.images as f64 / r.render_s.max(1e-9)
            );
        }
    }
    Ok(())
}
