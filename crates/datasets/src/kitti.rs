//! KITTI odometry: `sequences/NN/{image_0,image_1}/%06d.png`, `times.txt` (seconds),
//! `calib.txt` (`P0:` .. `P3:`, `Tr:` rows of 12 numbers; P0 needed, P1 for stereo),
//! optional ground truth `poses/NN.txt`. No IMU.

use crate::csv::Span;
use crate::error::{DatasetError, FaultKind, Sink};
use crate::image::png_size;
use crate::text::{ScanEnd, parse_f64, scan_data_lines};
use crate::worker::FrameJob;
use crate::{CameraStream, DatasetInfo, Format, Source};
use calib::{CameraCalib, Rig};
use camera::{Camera, CameraModelKind};
use geometry::{SE3, SO3};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn is_sequence(p: &Path) -> bool {
    p.join("times.txt").is_file() && p.join("image_0").is_dir()
}

/// The sequence folder of `path`: `path` itself, or the only `path/sequences/NN`.
fn resolve(path: &Path) -> Result<PathBuf, String> {
    if is_sequence(path) {
        return Ok(path.to_path_buf());
    }
    let seqs = path.join("sequences");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&seqs)
        .map_err(|_| "no times.txt + image_0/ and no sequences/ folder".to_string())?
        .flatten()
        .map(|e| e.path())
        .filter(|p| is_sequence(p))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err("sequences/ holds no sequence (NN/times.txt + NN/image_0/)".into()),
        n => Err(format!(
            "sequences/ holds {n} sequences; pass one of them (e.g. {})",
            found[0].display()
        )),
    }
}

pub(crate) fn looks_like(path: &Path) -> bool {
    is_sequence(path) || path.join("sequences").is_dir()
}

/// The 3×4 projection matrices and `Tr` of `calib.txt`, by key, with their line.
fn read_calib(path: &Path, sink: &mut Sink) -> BTreeMap<String, ([f64; 12], usize)> {
    let mut out = BTreeMap::new();
    scan_data_lines(path, sink, false, |line, sink| {
        let no = line.no;
        let Some((key, rest)) = line.text.split_once(':') else {
            sink.error(DatasetError::line(path, no, "expected 'KEY: 12 numbers'"));
            return;
        };
        let vals: Vec<&str> = rest.split_whitespace().collect();
        if vals.len() != 12 {
            sink.error(DatasetError::line(
                path,
                no,
                format!("{key}: expected 12 numbers, found {}", vals.len()),
            ));
            return;
        }
        let mut m = [0.0; 12];
        let mut ok = true;
        for (i, v) in vals.iter().enumerate() {
            match parse_f64(v, &format!("{key}[{i}]")) {
                Ok(x) => m[i] = x,
                Err(msg) => {
                    sink.error(DatasetError::line(path, no, msg));
                    ok = false;
                    break;
                }
            }
        }
        if ok {
            out.insert(key.trim().to_string(), (m, no));
        }
    });
    out
}

/// A pinhole camera (no distortion: KITTI images are rectified) from a projection matrix
/// `P = K [I | t]`, and `t = K⁻¹ P[:, 3]`, the translation of cam0 points into this camera.
fn pinhole(p: &[f64; 12]) -> Result<(Camera<f64>, Vector3<f64>), String> {
    let (fx, cx, fy, cy) = (p[0], p[2], p[5], p[6]);
    if fx <= 0.0 || fy <= 0.0 {
        return Err(format!("focal lengths must be positive (fx {fx}, fy {fy})"));
    }
    let tz = p[11];
    let ty = (p[7] - cy * tz) / fy;
    let tx = (p[3] - cx * tz - p[1] * ty) / fx;
    let cam = Camera::from_params(
        CameraModelKind::PinholeRadtan,
        &[fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0],
    )
    .map_err(|e| e.to_string())?;
    Ok((cam, Vector3::new(tx, ty, tz)))
}

/// Indexes a KITTI sequence: times, calibration, the images of every frame (sizes checked on
/// a sample in lint mode) and the ground truth beside `sequences/`.
pub(crate) fn scan(path: &Path, lint: bool, sink: &mut Sink) -> Option<(DatasetInfo, Source)> {
    let seq = match resolve(path) {
        Ok(s) => s,
        Err(msg) => {
            sink.error(DatasetError::file(
                path,
                format!("not a KITTI sequence: {msg}"),
            ));
            return None;
        }
    };
    let times_path = seq.join("times.txt");
    let times = read_times(&times_path, sink);
    if sink.stop() {
        return None;
    }
    let calib_path = seq.join("calib.txt");
    let stereo = seq.join("image_1").is_dir();
    let projections = read_projections(&calib_path, stereo, sink)?;
    let ncam = projections.len();
    let dirs: Vec<PathBuf> = (0..ncam).map(|k| seq.join(format!("image_{k}"))).collect();
    let jobs = frame_jobs(&times_path, &times, &dirs, sink);
    if jobs.is_empty() {
        sink.error(DatasetError::file(&seq, "no frame has its images"));
        return None;
    }
    let size = check_sizes(&jobs, lint, sink)?;
    let rig = pinhole_rig(&projections, size, &calib_path, sink)?;
    let ground_truth = ground_truth_of(&seq);
    if lint && let Some(gt) = &ground_truth {
        check_poses(gt, times.len(), sink);
    }
    let mut frames = Span::default();
    jobs.iter().for_each(|j| frames.push(j.t_ns));
    let cameras = (0..ncam)
        .map(|k| CameraStream {
            name: format!("image_{k}"),
            frames,
            image_size: Some(size),
            observations: None,
        })
        .collect();
    let info = DatasetInfo {
        format: Format::Kitti,
        root: seq.clone(),
        rig: Some(rig),
        calib_files: vec![calib_path],
        ground_truth,
        cameras,
        frames,
        imu: None,
        topics: Vec::new(),
    };
    let source = Source::Images {
        jobs: jobs.into(),
        sizes: vec![size; ncam],
        imu: None,
    };
    Some((info, source))
}

/// The projection rows of the cameras from `calib.txt`: `P0`, and `P1` when the sequence is
/// stereo (`image_1/` exists), with their line numbers. `None` after an error.
fn read_projections(
    calib_path: &Path,
    stereo: bool,
    sink: &mut Sink,
) -> Option<Vec<([f64; 12], usize)>> {
    let cal = read_calib(calib_path, sink);
    if sink.stop() {
        return None;
    }
    let Some(p0) = cal.get("P0") else {
        sink.error(DatasetError::file(
            calib_path,
            "no P0 row (the left camera)",
        ));
        return None;
    };
    if !stereo {
        return Some(vec![*p0]);
    }
    match cal.get("P1") {
        Some(p1) => Some(vec![*p0, *p1]),
        None => {
            sink.error(DatasetError::file(
                calib_path,
                "image_1/ exists but there is no P1 row (the right camera)",
            ));
            None
        }
    }
}

/// One job per time in `times.txt` whose image exists in every camera folder; a frame with a
/// missing image is a fault (dropped).
fn frame_jobs(
    times_path: &Path,
    times: &[(i64, usize)],
    dirs: &[PathBuf],
    sink: &mut Sink,
) -> Vec<FrameJob> {
    let mut jobs = Vec::with_capacity(times.len());
    for (i, &(t, line)) in times.iter().enumerate() {
        let files: Vec<PathBuf> = dirs.iter().map(|d| d.join(format!("{i:06}.png"))).collect();
        match files.iter().find(|f| !f.is_file()) {
            Some(missing) => sink.fault(
                FaultKind::UnreadableImage,
                DatasetError::line(
                    times_path,
                    line,
                    format!("frame {i}: image {} does not exist", missing.display()),
                ),
            ),
            None => jobs.push(FrameJob { t_ns: t, files }),
        }
    }
    jobs
}

/// The image size: the first image's. The last frame's images (lint mode: 50 evenly spaced
/// frames too) are checked against it. `None` after an error in strict mode.
fn check_sizes(jobs: &[FrameJob], lint: bool, sink: &mut Sink) -> Option<(u32, u32)> {
    let size = match png_size(&jobs[0].files[0]) {
        Ok(s) => s,
        Err(msg) => {
            sink.error(DatasetError::file(&jobs[0].files[0], msg));
            return None;
        }
    };
    let n = jobs.len();
    let step = if lint { n.div_ceil(50).max(1) } else { n };
    for i in (0..n).step_by(step).chain(std::iter::once(n - 1)) {
        for f in &jobs[i].files {
            match png_size(f) {
                Ok(s) if s != size => sink.error(DatasetError::file(
                    f,
                    format!(
                        "image is {}x{}, the first image ({}) is {}x{}",
                        s.0,
                        s.1,
                        jobs[0].files[0].display(),
                        size.0,
                        size.1
                    ),
                )),
                Ok(_) => {}
                Err(msg) => sink.fault(FaultKind::UnreadableImage, DatasetError::file(f, msg)),
            }
        }
        if sink.stop() {
            return None;
        }
    }
    Some(size)
}

/// The rig of rectified pinhole cameras from the projection rows; cam0 is the reference frame
/// (no IMU). `None` after an error.
fn pinhole_rig(
    projections: &[([f64; 12], usize)],
    size: (u32, u32),
    calib_path: &Path,
    sink: &mut Sink,
) -> Option<Rig> {
    let mut cams = Vec::new();
    for (k, (p, line)) in projections.iter().enumerate() {
        match pinhole(p) {
            Ok((camera, t_ck_c0)) => cams.push(CameraCalib {
                label: format!("cam{k}"),
                camera,
                width: size.0,
                height: size.1,
                // P_k maps cam0 points x to x + t: T_c0_ck = [I | -t]
                t_i_c: SE3::new(SO3::identity(), Vector3::zeros() - t_ck_c0),
                rate_hz: None,
            }),
            Err(msg) => {
                sink.error(DatasetError::line(
                    calib_path,
                    *line,
                    format!("P{k}: {msg}"),
                ));
                return None;
            }
        }
    }
    Some(Rig {
        cameras: cams,
        imu: None,
        time_offset_ns: 0,
    })
}

/// The ground truth of sequence `seq` (`.../sequences/NN`): `.../poses/NN.txt`, if it exists.
fn ground_truth_of(seq: &Path) -> Option<PathBuf> {
    let nn = seq.file_name()?.to_string_lossy().into_owned();
    let p = seq
        .parent()?
        .parent()?
        .join("poses")
        .join(format!("{nn}.txt"));
    p.is_file().then_some(p)
}

/// `times.txt`: one time in seconds per line, strictly increasing → (ns, line).
fn read_times(path: &Path, sink: &mut Sink) -> Vec<(i64, usize)> {
    let mut out: Vec<(i64, usize)> = Vec::new();
    let end = scan_data_lines(path, sink, true, |line, sink| {
        let no = line.no;
        let f: Vec<&str> = line.text.split_whitespace().collect();
        if f.len() != 1 {
            sink.error(DatasetError::line(
                path,
                no,
                format!("expected one time (seconds), found {} fields", f.len()),
            ));
            return;
        }
        let Some(t) = trajectory::parse_seconds_ns(f[0]) else {
            sink.error(DatasetError::line(
                path,
                no,
                format!(
                    "time '{}' is not a time in seconds (finite, within the i64 nanosecond range)",
                    f[0]
                ),
            ));
            return;
        };
        if let Some(&(t_prev, l_prev)) = out.last()
            && t <= t_prev
        {
            let what = if t == t_prev { "duplicate" } else { "unsorted" };
            sink.error(DatasetError::line(
                path,
                no,
                format!(
                    "{what} time {} s (line {l_prev} has {} s)",
                    f[0],
                    t_prev as f64 * 1e-9
                ),
            ));
            return;
        }
        out.push((t, no));
    });
    if end == ScanEnd::Done && out.is_empty() && sink.errors.is_empty() {
        sink.error(DatasetError::file(path, "no frame times"));
    }
    out
}

/// Ground-truth poses: 12 finite numbers per line, one line per frame.
fn check_poses(path: &Path, frames: usize, sink: &mut Sink) {
    let mut n = 0usize;
    let end = scan_data_lines(path, sink, false, |line, sink| {
        let no = line.no;
        let f: Vec<&str> = line.text.split_whitespace().collect();
        n += 1;
        if f.len() != 12 {
            let what = if line.terminated {
                ""
            } else {
                "truncated line: "
            };
            sink.error(DatasetError::line(
                path,
                no,
                format!("{what}expected 12 numbers (3x4 [R | t]), found {}", f.len()),
            ));
            return;
        }
        if let Some(msg) = f
            .iter()
            .enumerate()
            .find_map(|(i, v)| parse_f64(v, &format!("value {}", i + 1)).err())
        {
            sink.error(DatasetError::line(path, no, msg));
        }
    });
    if end == ScanEnd::Done && n != frames {
        sink.error(DatasetError::file(
            path,
            format!("{n} poses for {frames} frames in times.txt"),
        ));
    }
}
