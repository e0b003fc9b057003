//! `rootvio info`: describe and validate a dataset.
//!
//! Reads the whole dataset like a linter (every CSV line, every referenced image file decoded in
//! full, time order), prints what it holds and every problem with its location.
//! Exit code 2 when the dataset is unusable or an image cannot be decoded; recoverable faults
//! are warnings with counts.

use crate::CliError;
use clap::Args;
use datasets::{DatasetInfo, Format, OpenOptions, Report};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Dataset folder or file (may be left out with `--calib`: then only the calibration is
    /// read and printed).
    #[arg(required_unless_present = "calib")]
    pub path: Option<PathBuf>,
    /// Dataset format (detected from the layout by default).
    #[arg(long, value_parser = crate::auto_or::<Format>, default_value = "auto",
          value_name = "auto|euroc|kitti|mcap|stream")]
    pub format: ::std::option::Option<Format>,
    /// MCAP: image topic (repeat for stereo, in camera order); auto-detected by default.
    #[arg(long = "image-topic")]
    pub image_topics: Vec<String>,
    /// MCAP: IMU topic; auto-detected by default.
    #[arg(long)]
    pub imu_topic: Option<String>,
    /// Problems printed at most (all are counted).
    #[arg(long, default_value_t = 200)]
    pub max_problems: usize,
    /// Calibration to use instead of the dataset's own (Kalibr camchain YAML, or Basalt JSON),
    /// e.g. for an MCAP recording without one beside it.
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
}

pub fn execute(a: InfoArgs) -> Result<(), CliError> {
    let format = a.format;
    let rig = a
        .calib
        .as_deref()
        .map(crate::cmd_run::load_calib)
        .transpose()?;
    let Some(path) = a.path else {
        // `info --calib FILE` alone: the calibration as a run would read it
        let (Some(rig), Some(file)) = (rig, a.calib) else {
            unreachable!("clap requires PATH unless --calib is given")
        };
        out!("{}", describe_rig(&rig, &[file]));
        return Ok(());
    };
    let opts = OpenOptions {
        format,
        image_topics: a.image_topics,
        imu_topic: a.imu_topic,
        rig,
    };
    let a_path = path;
    let mut report = datasets::validate(&a_path, &opts);
    let images = check_images(&report.images);
    // nothing could be indexed: the first error is the one-line message
    let Some(info) = &report.info else {
        return Err(match report.errors.into_iter().next() {
            Some(e) => CliError::msg(e),
            None => CliError::Msg(format!("{}: not a dataset", a_path.display())),
        });
    };
    out!("{}", describe(info));
    if !report.images.is_empty() {
        outln!(
            "images:       {} decoded, {} unreadable",
            images.checked - images.unreadable.len(),
            images.unreadable.len()
        );
    }
    // unreadable images are errors here (a run would drop their frames)
    let first_images: Vec<String> = images
        .unreadable
        .iter()
        .take(SHOWN_IMAGES)
        .map(|(p, e)| format!("{}: {e}", p.display()))
        .collect();
    for (p, e) in images.unreadable.iter().take(a.max_problems) {
        report.errors.push(datasets::DatasetError::File {
            path: p.clone(),
            msg: e.clone(),
        });
    }
    report.errors_omitted += images.unreadable.len().saturating_sub(a.max_problems);
    out!("{}", problems(&report, a.max_problems));
    if !images.unreadable.is_empty() {
        let n = images.unreadable.len();
        let more = if n > SHOWN_IMAGES { ", ..." } else { "" };
        return Err(CliError::Msg(format!(
            "{}: {n} of {} images unreadable: {}{more}",
            a_path.display(),
            images.checked,
            first_images.join("; ")
        )));
    }
    if report.usable() {
        Ok(())
    } else {
        let n = report.errors.len() + report.errors_omitted;
        let first = report
            .errors
            .first()
            .map(|e| e.to_string())
            .unwrap_or_default();
        Err(CliError::Msg(format!(
            "{}: unusable, {n} error(s); first: {first}",
            a_path.display()
        )))
    }
}

/// Unreadable images named in the one-line error.
const SHOWN_IMAGES: usize = 3;

/// The outcome of decoding every image.
#[derive(Debug, Default)]
pub struct ImageCheck {
    /// Images decoded (or tried).
    pub checked: usize,
    /// The ones that failed, with why, in dataset order.
    pub unreadable: Vec<(PathBuf, String)>,
}

/// Decodes every image in parallel and drops the pixels at once (memory stays at about one
/// image per thread); collects the failures in input order.
pub fn check_images(files: &[PathBuf]) -> ImageCheck {
    use rayon::prelude::*;
    let unreadable = files
        .par_iter()
        .filter_map(|f| datasets::check_png(f).err().map(|e| (f.clone(), e)))
        .collect();
    ImageCheck {
        checked: files.len(),
        unreadable,
    }
}

fn rate(r: Option<f64>) -> String {
    r.map(|r| format!("{r:.2} Hz"))
        .unwrap_or_else(|| "-".into())
}

/// The description block.
/// The calibration lines of `info`: cameras (model, size, intrinsics, extrinsics) and the IMU
/// noise; `calib_files` are named as the source.
pub fn describe_rig(rig: &calib::Rig, calib_files: &[PathBuf]) -> String {
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str(&l);
        s.push('\n');
    };
    line(format!(
        "calibration:  {} camera(s), time offset {} ns{}",
        rig.cameras.len(),
        rig.time_offset_ns,
        if calib_files.is_empty() {
            String::new()
        } else {
            format!(
                " (from {})",
                calib_files
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    ));
    for c in &rig.cameras {
        let p: Vec<String> = c
            .camera
            .params()
            .iter()
            .map(|v| format!("{v:.6}"))
            .collect();
        let t = c.t_i_c.t;
        // radtan with zero distortion is a plain pinhole (KITTI's rectified images);
        // without an IMU the extrinsics are relative to cam0 (the body frame)
        let pinhole = c.camera.model_name() == "pinhole-radtan"
            && c.camera.params().iter().skip(4).all(|v| *v == 0.0);
        let model = if pinhole {
            "pinhole (radtan with zero distortion)"
        } else {
            c.camera.model_name()
        };
        let frame = if rig.imu.is_some() { "t_i_c" } else { "t_c0_c" };
        line(format!(
            "  {:<11} {} {}x{} [{}], {frame} = ({:.4}, {:.4}, {:.4}) m",
            c.label,
            model,
            c.width,
            c.height,
            p.join(", "),
            t.x,
            t.y,
            t.z
        ));
    }
    if let Some(imu) = &rig.imu {
        let n = &imu.noise;
        line(format!(
            "  imu         gyro noise {:.3e} rad/s/sqrt(Hz), gyro walk {:.3e}, accel noise {:.3e} m/s^2/sqrt(Hz), accel walk {:.3e}",
            n.gyro_noise_density, n.gyro_random_walk, n.accel_noise_density, n.accel_random_walk
        ));
    }
    s
}

pub fn describe(info: &DatasetInfo) -> String {
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str(&l);
        s.push('\n');
    };
    line(format!("dataset:      {}", info.root.display()));
    line(format!("format:       {}", info.format));
    if let Some((t0, t1)) = info.time_span_ns() {
        line(format!(
            "time span:    {t0} .. {t1} ns ({:.3} s)",
            info.duration_s()
        ));
    }
    line(format!(
        "frames:       {} synchronized, {} camera(s), {}",
        info.frames.count,
        info.camera_count(),
        rate(info.camera_rate_hz())
    ));
    for c in &info.cameras {
        let size = c
            .image_size
            .map(|(w, h)| format!("{w}x{h}"))
            .unwrap_or_else(|| "size unknown".into());
        let obs = c
            .observations
            .map(|n| format!(", {n} feature observations"))
            .unwrap_or_default();
        line(format!(
            "  {:<11} {} frames, {}, {size}{obs}",
            c.name,
            c.frames.count,
            rate(c.frames.rate_hz())
        ));
    }
    match &info.imu {
        Some(i) => line(format!(
            "imu:          {} ({} samples, {})",
            i.name,
            i.samples.count,
            rate(i.samples.rate_hz())
        )),
        None => line("imu:          none".into()),
    }
    match &info.rig {
        Some(rig) => describe_rig(rig, &info.calib_files)
            .lines()
            .for_each(|l| line(l.to_string())),
        None => line("calibration:  none".into()),
    }
    match &info.ground_truth {
        Some(p) => line(format!("ground truth: {}", p.display())),
        None => line("ground truth: none".into()),
    }
    if !info.topics.is_empty() {
        line(format!("topics:       {}", info.topics.len()));
        for t in &info.topics {
            line(format!(
                "  [{}] {} {} ({} / {}) {} messages",
                t.id, t.topic, t.schema, t.schema_encoding, t.message_encoding, t.messages
            ));
        }
    }
    s
}

/// The problems block: errors with locations, then warnings with counts.
pub fn problems(r: &Report, max: usize) -> String {
    let mut s = String::new();
    let n_err = r.errors.len() + r.errors_omitted;
    if n_err == 0 && r.faults.is_empty() {
        s.push_str("check:        OK, no problems found\n");
        return s;
    }
    if n_err > 0 {
        s.push_str(&format!("errors:       {n_err}\n"));
        for e in r.errors.iter().take(max) {
            s.push_str(&format!("  error: {e}\n"));
        }
        if n_err > max.min(r.errors.len()) {
            s.push_str(&format!(
                "  ... and {} more\n",
                n_err - max.min(r.errors.len())
            ));
        }
    }
    if !r.faults.is_empty() {
        s.push_str(&format!(
            "warnings:     {} (recoverable: the reader skips these items)\n",
            r.faults.total()
        ));
        for (kind, n) in r.faults.counts() {
            s.push_str(&format!("  {n} x {kind}\n"));
        }
        for f in r.faults.first().iter().take(max) {
            s.push_str(&format!("  warning: {}\n", f.error));
        }
        let shown = r.faults.first().len().min(max) as u64;
        if r.faults.total() > shown {
            s.push_str(&format!("  ... and {} more\n", r.faults.total() - shown));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn args(path: &Path) -> InfoArgs {
        InfoArgs {
            path: Some(path.to_path_buf()),
            format: None,
            image_topics: Vec::new(),
            imu_topic: None,
            max_problems: 200,
            calib: None,
        }
    }

    #[test]
    fn info_validates_and_fails_on_unusable_data() {
        let Some(kitti) = shared_data::path("kitti_01_frames_000000-000050") else {
            return;
        };
        execute(args(&kitti)).unwrap();
        let d = tempfile::tempdir().unwrap();
        let seq = d.path().join("sequences/01");
        std::fs::create_dir_all(seq.join("image_0")).unwrap();
        for i in 0..3 {
            let f = format!("image_0/{i:06}.png");
            std::fs::copy(kitti.join("sequences/01").join(&f), seq.join(&f)).unwrap();
        }
        std::fs::copy(kitti.join("sequences/01/calib.txt"), seq.join("calib.txt")).unwrap();
        std::fs::write(seq.join("times.txt"), "0.0\n0.1\n0.2\n").unwrap();
        let r = datasets::validate(&seq, &OpenOptions::default());
        let text = describe(r.info.as_ref().unwrap());
        assert!(
            text.contains("1241x376") && text.contains("ground truth: none"),
            "{text}"
        );
        assert!(problems(&r, 10).contains("OK, no problems found"));
        // a pose file with a bad line makes the dataset unusable: exit code 2 via CliError
        std::fs::create_dir_all(d.path().join("poses")).unwrap();
        std::fs::write(d.path().join("poses/01.txt"), "1 0 0\n").unwrap();
        let e = execute(args(&seq)).unwrap_err().to_string();
        assert!(
            e.contains("unusable, 2 error(s)") && e.contains("poses/01.txt:1"),
            "{e}"
        );
    }
}
