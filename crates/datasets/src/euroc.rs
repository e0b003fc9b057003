//! EuRoC MAV / TUM-VI ASL layout: `mav0/camN/data.csv` + `data/*.png`, `mav0/imu0/data.csv`,
//! `mav0/*/sensor.yaml`, ground truth in `state_groundtruth_estimate0/` (EuRoC) or `mocap0/`
//! (TUM-VI).

use crate::csv::{CamRow, Span, scan_cam_index, scan_imu, scan_numeric_rows};
use crate::error::{DatasetError, FaultKind, Sink};
use crate::image::png_size;
use crate::worker::FrameJob;
use crate::{CameraStream, DatasetInfo, Format, ImuStream, Source, rig_or_report};
use std::path::{Path, PathBuf};

/// The `mav0` folder of `path` (`path/mav0`, or `path` itself when it is one).
pub(crate) fn resolve(path: &Path) -> Option<PathBuf> {
    // `exists`, not `is_file`: a data.csv that is a folder is reported as such by the scan
    let m = path.join("mav0");
    if m.join("cam0/data.csv").exists() || m.join("imu0/data.csv").exists() {
        return Some(m);
    }
    (path.join("cam0/data.csv").exists() && path.join("cam0/data").is_dir())
        .then(|| path.to_path_buf())
}

/// Images checked for their size in lint mode, per camera (evenly spaced, first and last included).
const SIZE_SAMPLE: usize = 50;

/// Indexes an ASL folder. Strict mode stops at the first error; lint mode also scans the
/// ground truth and checks image sizes on a sample.
pub(crate) fn scan(
    path: &Path,
    have_rig: bool,
    lint: bool,
    sink: &mut Sink,
) -> Option<(DatasetInfo, Source)> {
    let Some(mav0) = resolve(path) else {
        sink.error(DatasetError::file(
            path,
            "not an ASL (EuRoC/TUM-VI) folder: no mav0/cam0/data.csv or mav0/imu0/data.csv",
        ));
        return None;
    };
    let (rows, missing) = scan_cameras(&mav0, sink)?;
    let imu_csv = mav0.join("imu0/data.csv");
    let imu = scan_imu_stream(&mav0, &imu_csv, sink);
    if sink.stop() {
        return None;
    }
    let ground_truth = ["state_groundtruth_estimate0", "mocap0"]
        .iter()
        .map(|d| mav0.join(d).join("data.csv"))
        .find(|p| p.is_file());
    if lint && let Some(gt) = &ground_truth {
        // EuRoC: 17 columns (pose, velocity, biases); TUM-VI mocap0: 8 (pose)
        scan_numeric_rows(gt, &[17, 8], sink);
    }
    let (rig, calib_files) = load_rig(&mav0, rows.len(), have_rig, sink);
    if sink.stop() {
        return None;
    }
    let mut sizes: Vec<(u32, u32)> = Vec::new();
    let mut cameras = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        let calib_size = rig
            .as_ref()
            .and_then(|rig| rig.cameras.get(k))
            .map(|c| (c.width, c.height));
        let size = check_sizes(
            &mav0.join(format!("cam{k}/data.csv")),
            r,
            calib_size,
            lint,
            sink,
        )?;
        let mut span = Span::default();
        r.iter().for_each(|row| span.push(row.t_ns));
        cameras.push(CameraStream {
            name: format!("cam{k}"),
            frames: span,
            image_size: size,
            observations: None,
        });
        sizes.push(size.unwrap_or((0, 0)));
    }
    let jobs = pair_frames(&mav0, &rows, &missing, sink);
    let mut frames = Span::default();
    jobs.iter().for_each(|j| frames.push(j.t_ns));
    if jobs.is_empty() && sink.errors.is_empty() {
        sink.error(DatasetError::file(&mav0, "no usable camera frame"));
    }
    let info = DatasetInfo {
        format: Format::Euroc,
        root: mav0.clone(),
        rig,
        calib_files,
        ground_truth,
        cameras,
        frames,
        imu: imu.clone(),
        topics: Vec::new(),
    };
    let source = Source::Images {
        jobs: jobs.into(),
        sizes,
        imu: imu.map(|_| imu_csv),
    };
    Some((info, source))
}

/// Camera rows and the stamps whose image is missing, per camera.
type CameraRows = (Vec<Vec<CamRow>>, Vec<Vec<i64>>);

/// Reads the index of every camera folder cam0, cam1, ... (as long as they exist). A listed
/// image that does not exist drops its frame (a fault); its stamp is kept in the second list
/// so that the frame is counted once. `None` when strict mode stops or there is no camera.
fn scan_cameras(mav0: &Path, sink: &mut Sink) -> Option<CameraRows> {
    let mut rows: Vec<Vec<CamRow>> = Vec::new();
    let mut missing: Vec<Vec<i64>> = Vec::new();
    for k in 0.. {
        let dir = mav0.join(format!("cam{k}"));
        if !dir.is_dir() {
            break;
        }
        let csv = dir.join("data.csv");
        let mut r = scan_cam_index(&csv, &dir.join("data"), sink);
        if sink.stop() {
            return None;
        }
        let mut gone = Vec::new();
        r.retain(|row| {
            let ok = row.file.is_file();
            if !ok {
                gone.push(row.t_ns);
                sink.fault(
                    FaultKind::UnreadableImage,
                    DatasetError::line(
                        &csv,
                        row.line,
                        format!("image {} does not exist", row.file.display()),
                    ),
                );
            }
            ok
        });
        rows.push(r);
        missing.push(gone);
    }
    if rows.is_empty() {
        sink.error(DatasetError::file(mav0, "no camera folder (cam0)"));
        return None;
    }
    Some((rows, missing))
}

/// Scans `imu0/data.csv` when it exists; an `imu0/` folder without it is an error.
fn scan_imu_stream(mav0: &Path, imu_csv: &Path, sink: &mut Sink) -> Option<ImuStream> {
    if imu_csv.exists() {
        scan_imu(imu_csv, sink).map(|samples| ImuStream {
            name: "imu0".into(),
            samples,
        })
    } else {
        if mav0.join("imu0").is_dir() {
            sink.error(DatasetError::file(imu_csv, "missing"));
        }
        None
    }
}

/// The calibration from the `sensor.yaml` files of `ncam` cameras (and the IMU's, when
/// present), with the files read. Missing camera files are an error unless a rig is given.
fn load_rig(
    mav0: &Path,
    ncam: usize,
    have_rig: bool,
    sink: &mut Sink,
) -> (Option<calib::Rig>, Vec<PathBuf>) {
    let cam_yamls: Vec<PathBuf> = (0..ncam)
        .map(|k| mav0.join(format!("cam{k}/sensor.yaml")))
        .collect();
    let imu_yaml = Some(mav0.join("imu0/sensor.yaml")).filter(|p| p.is_file());
    if cam_yamls.iter().all(|p| p.is_file()) {
        let refs: Vec<&Path> = cam_yamls.iter().map(PathBuf::as_path).collect();
        let loaded = calib::load_euroc_sensor_yaml(&refs, imu_yaml.as_deref());
        let files = cam_yamls.iter().cloned().chain(imu_yaml).collect();
        return rig_or_report(loaded, files, sink);
    }
    if !have_rig {
        let missing = cam_yamls
            .iter()
            .find(|p| !p.is_file())
            .unwrap_or(&cam_yamls[0]);
        sink.error(DatasetError::file(
            missing,
            "missing: the ASL folder carries no calibration for this camera (or pass one)",
        ));
    }
    (None, Vec::new())
}

/// The image size of one camera: the calibration's, else its first image's. Checks the
/// headers of the first and last images (lint mode: [`SIZE_SAMPLE`] evenly spaced ones too)
/// against it. `None` when strict mode stops; `Some(None)` when no size is known.
fn check_sizes(
    csv: &Path,
    r: &[CamRow],
    calib_size: Option<(u32, u32)>,
    lint: bool,
    sink: &mut Sink,
) -> Option<Option<(u32, u32)>> {
    let first = r.first().and_then(|row| match png_size(&row.file) {
        Ok(s) => Some(s),
        Err(msg) => {
            sink.fault(
                FaultKind::UnreadableImage,
                DatasetError::file(&row.file, msg),
            );
            None
        }
    });
    let Some(size) = calib_size.or(first) else {
        return Some(None);
    };
    let n = r.len();
    let step = if lint {
        n.div_ceil(SIZE_SAMPLE).max(1)
    } else {
        n.max(1)
    };
    let sample = (0..n).step_by(step).chain(n.checked_sub(1));
    for i in sample {
        let row = &r[i];
        match png_size(&row.file) {
            Ok(s) if s != size => sink.error(DatasetError::file(
                &row.file,
                format!(
                    "image is {}x{}, {} says {}x{} (listed at {}:{})",
                    s.0,
                    s.1,
                    if calib_size.is_some() {
                        "the calibration"
                    } else {
                        "the first image"
                    },
                    size.0,
                    size.1,
                    csv.display(),
                    row.line
                ),
            )),
            Ok(_) => {}
            Err(msg) if i > 0 => sink.fault(
                FaultKind::UnreadableImage,
                DatasetError::file(&row.file, msg),
            ),
            Err(_) => {} // the first image was reported above
        }
        if sink.stop() {
            return None;
        }
    }
    Some(Some(size))
}

/// Synchronized frames: the stamps every camera has (cameras of an ASL rig are triggered
/// together). Frames missing in some camera are faults, except where the camera lists the
/// stamp but its image file is missing (`missing[k]`, sorted): that frame was counted as an
/// unreadable image already.
fn pair_frames(
    mav0: &Path,
    rows: &[Vec<CamRow>],
    missing: &[Vec<i64>],
    sink: &mut Sink,
) -> Vec<FrameJob> {
    let n = rows.len();
    let mut idx = vec![0usize; n];
    let mut jobs = Vec::with_capacity(rows[0].len());
    loop {
        let heads: Vec<Option<&CamRow>> = (0..n).map(|k| rows[k].get(idx[k])).collect();
        if heads.iter().all(Option::is_none) {
            break;
        }
        let t = heads.iter().flatten().map(|r| r.t_ns).min().unwrap_or(0);
        let all = heads.iter().all(|h| h.is_some_and(|r| r.t_ns == t));
        if all {
            jobs.push(FrameJob {
                t_ns: t,
                files: heads.iter().flatten().map(|r| r.file.clone()).collect(),
            });
        }
        for k in 0..n {
            if let Some(r) = heads[k].filter(|r| r.t_ns == t) {
                let counted = missing.iter().any(|m| m.binary_search(&t).is_ok());
                if !all && !counted {
                    sink.fault(
                        FaultKind::UnpairedFrame,
                        DatasetError::line(
                            &mav0.join(format!("cam{k}/data.csv")),
                            r.line,
                            format!("frame {t} has no image in every camera"),
                        ),
                    );
                }
                idx[k] += 1;
            }
        }
    }
    jobs
}
