//! Kalibr `camchain(-imucam).yaml` and `imu.yaml`, as Kalibr writes them and OpenVINS ships them
//! (`T_cam_imu` and/or `T_imu_cam`, `%YAML:1.0` header, `timeshift_cam_imu`).

use crate::yaml::{Field, line_of, opt, parse, req};
use crate::{
    CalibError, CameraCalib, Ctx, ImuCalib, Rig, camera_from_kalibr, camera_to_kalibr,
    check_same_transform, fmt_f64, fmt_list, push_noise_line, read_file, se3_from_rows, se3_rows,
    secs_to_ns, write_file,
};
use geometry::SE3;
use serde::Deserialize;
use serde_saphyr::Spanned;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

#[derive(Deserialize)]
struct KalibrCam {
    #[serde(rename = "T_cam_imu", default)]
    t_cam_imu: Field<Vec<Vec<f64>>>,
    #[serde(rename = "T_imu_cam", default)]
    t_imu_cam: Field<Vec<Vec<f64>>>,
    #[serde(default)]
    camera_model: Field<String>,
    #[serde(default)]
    distortion_model: Field<String>,
    #[serde(default)]
    distortion_coeffs: Field<Vec<f64>>,
    #[serde(default)]
    intrinsics: Field<Vec<f64>>,
    #[serde(default)]
    resolution: Field<Vec<u32>>,
    #[serde(default)]
    timeshift_cam_imu: Field<f64>,
    /// rootvio extension (Kalibr has no camera rate); optional.
    #[serde(default)]
    rate_hz: Field<f64>,
}

#[derive(Deserialize)]
struct KalibrImu {
    #[serde(rename = "T_i_b", default)]
    t_i_b: Field<Vec<Vec<f64>>>,
    #[serde(default)]
    accelerometer_noise_density: Field<f64>,
    #[serde(default)]
    accelerometer_random_walk: Field<f64>,
    #[serde(default)]
    gyroscope_noise_density: Field<f64>,
    #[serde(default)]
    gyroscope_random_walk: Field<f64>,
    #[serde(default)]
    update_rate: Field<f64>,
    #[serde(default)]
    time_offset: Field<f64>,
    #[serde(rename = "Tw", default)]
    tw: Field<Vec<Vec<f64>>>,
    #[serde(rename = "R_IMUtoGYRO", default)]
    r_imu_to_gyro: Field<Vec<Vec<f64>>>,
    #[serde(rename = "Ta", default)]
    ta: Field<Vec<Vec<f64>>>,
    #[serde(rename = "R_IMUtoACC", default)]
    r_imu_to_acc: Field<Vec<Vec<f64>>>,
    #[serde(rename = "Tg", default)]
    tg: Field<Vec<Vec<f64>>>,
}

/// Index of a `camN` key.
fn cam_index(key: &str) -> Option<usize> {
    key.strip_prefix("cam")?.parse().ok()
}

/// Loads a Kalibr camchain (or camchain-imucam) file and, optionally, a Kalibr IMU file.
///
/// `T_i_c` comes from `T_imu_cam` if present, else from the inverse of `T_cam_imu`; if both are
/// present they must agree. Without `T_*` (a plain camchain) `T_i_c` is an error: rootvio needs
/// camera–IMU extrinsics. Every camera's `timeshift_cam_imu` (default 0) must be the same.
pub fn load_kalibr(camchain: &Path, imu: Option<&Path>) -> Result<Rig, CalibError> {
    let text = read_file(camchain)?;
    let entries: BTreeMap<String, Spanned<KalibrCam>> = parse(camchain, &text)?;
    let mut indexed = Vec::with_capacity(entries.len());
    for (key, entry) in entries {
        let Some(i) = cam_index(&key) else {
            return Err(CalibError::BadField {
                file: camchain.to_path_buf(),
                field: key,
                line: line_of(&entry),
                msg: "unexpected top-level key in a Kalibr camchain (expected cam0, cam1, ...)"
                    .into(),
            });
        };
        indexed.push((i, key, entry));
    }
    indexed.sort_by_key(|(i, _, _)| *i);
    if indexed.is_empty() {
        return Err(CalibError::MissingField {
            file: camchain.to_path_buf(),
            field: "cam0".into(),
            line: None,
        });
    }
    for (n, (i, key, e)) in indexed.iter().enumerate() {
        if *i != n {
            return Err(CalibError::BadField {
                file: camchain.to_path_buf(),
                field: key.clone(),
                line: line_of(e),
                msg: format!(
                    "cameras must be numbered cam0..cam{} without gaps",
                    indexed.len() - 1
                ),
            });
        }
    }
    let mut cameras = Vec::with_capacity(indexed.len());
    let mut offset: Option<(i64, String)> = None;
    for (_, key, entry) in &indexed {
        let (cam, shift) = kalibr_camera(camchain, key, entry)?;
        match &offset {
            None => offset = Some((shift, key.clone())),
            Some((o, first)) if *o != shift => {
                return Err(CalibError::BadField {
                    file: camchain.to_path_buf(),
                    field: format!("{key}.timeshift_cam_imu"),
                    line: entry.value.timeshift_cam_imu.as_ref().and_then(line_of),
                    msg: format!(
                        "differs from {first}'s ({shift} ns vs {o} ns); rootvio supports one camera–IMU offset per rig"
                    ),
                });
            }
            _ => {}
        }
        cameras.push(cam);
    }
    let imu = imu.map(load_kalibr_imu).transpose()?;
    Ok(Rig {
        cameras,
        imu,
        time_offset_ns: offset.map_or(0, |(o, _)| o),
    })
}

fn kalibr_camera(
    file: &Path,
    key: &str,
    entry: &Spanned<KalibrCam>,
) -> Result<(CameraCalib, i64), CalibError> {
    let e = &entry.value;
    let pl = line_of(entry);
    let (cm, ctx_cm) = req(file, key, "camera_model", pl, &e.camera_model)?;
    let (intr, ctx_intr) = req(file, key, "intrinsics", pl, &e.intrinsics)?;
    let (res, ctx_res) = req(file, key, "resolution", pl, &e.resolution)?;
    // Distortion is optional only for models that have none (ds, eucm, undistorted pinhole).
    let (dm, ctx_dm) =
        opt(file, key, "distortion_model", &e.distortion_model).unwrap_or_else(|| {
            (
                "none".into(),
                Ctx {
                    file,
                    field: format!("{key}.distortion_model"),
                    line: pl,
                },
            )
        });
    let (coeffs, ctx_coeffs) = match opt(file, key, "distortion_coeffs", &e.distortion_coeffs) {
        Some(v) => v,
        None if dm.trim().eq_ignore_ascii_case("none") => (
            vec![],
            Ctx {
                file,
                field: format!("{key}.distortion_coeffs"),
                line: pl,
            },
        ),
        None => {
            return Err(CalibError::MissingField {
                file: file.to_path_buf(),
                field: format!("{key}.distortion_coeffs"),
                line: pl,
            });
        }
    };
    let camera = camera_from_kalibr(
        &cm,
        &dm,
        &intr,
        &coeffs,
        &ctx_cm,
        &ctx_dm,
        &ctx_intr,
        &ctx_coeffs,
    )?;
    crate::check_resolution(&res).map_err(|m| ctx_res.bad(m))?;
    let from_imu_cam = opt(file, key, "T_imu_cam", &e.t_imu_cam)
        .map(|(rows, ctx)| se3_from_rows(&rows, &ctx).map(|t| (t, ctx)))
        .transpose()?;
    let from_cam_imu = opt(file, key, "T_cam_imu", &e.t_cam_imu)
        .map(|(rows, ctx)| se3_from_rows(&rows, &ctx).map(|t| (t.inverse(), ctx)))
        .transpose()?;
    let t_i_c = match (from_imu_cam, from_cam_imu) {
        (Some((a, _)), Some((b, ctx))) => {
            check_same_transform(&a, &b, &ctx)?;
            a
        }
        (Some((a, _)), None) => a,
        (None, Some((b, _))) => b,
        (None, None) => {
            return Err(CalibError::MissingField {
                file: file.to_path_buf(),
                field: format!("{key}.T_cam_imu (or T_imu_cam)"),
                line: pl,
            });
        }
    };
    let shift = match opt(file, key, "timeshift_cam_imu", &e.timeshift_cam_imu) {
        Some((s, ctx)) => secs_to_ns(s, &ctx)?,
        None => 0,
    };
    let rate_hz = match opt(file, key, "rate_hz", &e.rate_hz) {
        Some((r, ctx)) if !(r.is_finite() && r > 0.0) => {
            return Err(ctx.bad(format!("rate must be > 0, got {r}")));
        }
        Some((r, _)) => Some(r),
        None => None,
    };
    Ok((
        CameraCalib {
            label: key.to_string(),
            camera,
            width: res[0],
            height: res[1],
            t_i_c,
            rate_hz,
        },
        shift,
    ))
}

/// Checks an optional 3×3 matrix field equals `expected` (identity or zero).
fn check_matrix(
    file: &Path,
    key: &str,
    name: &str,
    f: &Field<Vec<Vec<f64>>>,
    identity: bool,
) -> Result<(), CalibError> {
    let Some((rows, ctx)) = opt(file, key, name, f) else {
        return Ok(());
    };
    let n = rows.len();
    let ok = rows.iter().enumerate().all(|(i, r)| {
        r.len() == n
            && r.iter()
                .enumerate()
                .all(|(j, v)| *v == if identity && i == j { 1.0 } else { 0.0 })
    });
    if !ok {
        let what = if identity { "identity" } else { "zero" };
        return Err(ctx.bad(format!(
            "must be {what}: rootvio models an ideal IMU (no scale, misalignment, g-sensitivity or IMU-body offset)"
        )));
    }
    Ok(())
}

fn load_kalibr_imu(path: &Path) -> Result<ImuCalib, CalibError> {
    let text = read_file(path)?;
    let entries: BTreeMap<String, Spanned<KalibrImu>> = parse(path, &text)?;
    if let Some(k) = entries.keys().find(|k| *k != "imu0") {
        return Err(CalibError::BadField {
            file: path.to_path_buf(),
            field: k.clone(),
            line: entries.get(k).and_then(line_of),
            msg: "unexpected top-level key (rootvio reads exactly one IMU, imu0)".into(),
        });
    }
    let Some(entry) = entries.get("imu0") else {
        return Err(CalibError::MissingField {
            file: path.to_path_buf(),
            field: "imu0".into(),
            line: None,
        });
    };
    let e = &entry.value;
    let pl = line_of(entry);
    let positive = |name: &str, f: &Field<f64>| -> Result<f64, CalibError> {
        let (v, ctx) = req(path, "imu0", name, pl, f)?;
        if !(v.is_finite() && v >= 0.0) {
            return Err(ctx.bad(format!("must be finite and ≥ 0, got {v}")));
        }
        Ok(v)
    };
    let noise = imu::ImuNoise {
        gyro_noise_density: positive("gyroscope_noise_density", &e.gyroscope_noise_density)?,
        gyro_random_walk: positive("gyroscope_random_walk", &e.gyroscope_random_walk)?,
        accel_noise_density: positive(
            "accelerometer_noise_density",
            &e.accelerometer_noise_density,
        )?,
        accel_random_walk: positive("accelerometer_random_walk", &e.accelerometer_random_walk)?,
    };
    let rate_hz = positive("update_rate", &e.update_rate)?;
    if rate_hz == 0.0 {
        let (_, ctx) = req(path, "imu0", "update_rate", pl, &e.update_rate)?;
        return Err(ctx.bad("must be > 0"));
    }
    check_matrix(path, "imu0", "T_i_b", &e.t_i_b, true)?;
    if let Some((t, ctx)) = opt(path, "imu0", "time_offset", &e.time_offset)
        && t != 0.0
    {
        return Err(ctx.bad(
            "a non-zero IMU time_offset is not supported (use the camchain's timeshift_cam_imu)",
        ));
    }
    check_matrix(path, "imu0", "Tw", &e.tw, true)?;
    check_matrix(path, "imu0", "R_IMUtoGYRO", &e.r_imu_to_gyro, true)?;
    check_matrix(path, "imu0", "Ta", &e.ta, true)?;
    check_matrix(path, "imu0", "R_IMUtoACC", &e.r_imu_to_acc, true)?;
    check_matrix(path, "imu0", "Tg", &e.tg, false)?;
    Ok(ImuCalib { noise, rate_hz })
}

fn push_matrix(out: &mut String, name: &str, rows: &[[f64; 4]; 4]) {
    let _ = writeln!(out, "  {name}:");
    for r in rows {
        let _ = writeln!(out, "    - {}", fmt_list(r));
    }
}

/// Writes a Kalibr camchain-imucam file (both `T_cam_imu` and `T_imu_cam`, `%YAML:1.0` header so
/// OpenVINS reads it) and a Kalibr IMU file. The rig must have an IMU.
pub fn write_kalibr(rig: &Rig, camchain: &Path, imu: &Path) -> Result<(), CalibError> {
    let Some(imu_calib) = &rig.imu else {
        return Err(CalibError::Unrepresentable {
            file: imu.to_path_buf(),
            format: "Kalibr IMU YAML",
            msg: "the rig has no IMU".into(),
        });
    };
    let mut out = String::from(
        "%YAML:1.0\n# Written by rootvio (Kalibr camchain-imucam layout).\n\
         # T_cam_imu maps IMU-frame points into the camera frame; T_imu_cam is its inverse.\n\
         # timeshift_cam_imu [s]: t_imu = t_cam + timeshift_cam_imu.\n",
    );
    let shift = rig.time_offset_ns as f64 / 1e9;
    let n = rig.cameras.len();
    for (i, c) in rig.cameras.iter().enumerate() {
        let (cm, dm, intr, coeffs) = camera_to_kalibr(&c.camera);
        let _ = writeln!(out, "cam{i}:");
        push_matrix(&mut out, "T_cam_imu", &se3_rows(&c.t_i_c.inverse()));
        push_matrix(&mut out, "T_imu_cam", &se3_rows(&c.t_i_c));
        let overlaps: Vec<String> = (0..n).filter(|j| *j != i).map(|j| j.to_string()).collect();
        let _ = writeln!(out, "  cam_overlaps: [{}]", overlaps.join(", "));
        let _ = writeln!(out, "  camera_model: {cm}");
        let _ = writeln!(out, "  distortion_model: {dm}");
        let _ = writeln!(out, "  distortion_coeffs: {}", fmt_list(&coeffs));
        let _ = writeln!(out, "  intrinsics: {}", fmt_list(&intr));
        let _ = writeln!(out, "  resolution: [{}, {}]", c.width, c.height);
        let _ = writeln!(out, "  timeshift_cam_imu: {}", fmt_f64(shift));
        if let Some(r) = c.rate_hz {
            let _ = writeln!(out, "  rate_hz: {}", fmt_f64(r));
        }
        let _ = writeln!(out, "  rostopic: /cam{i}/image_raw");
    }
    write_file(camchain, &out)?;
    let nz = &imu_calib.noise;
    let mut out = String::from(
        "%YAML:1.0\n# Written by rootvio (Kalibr imu.yaml layout, continuous-time densities).\nimu0:\n",
    );
    push_matrix(&mut out, "T_i_b", &se3_rows(&SE3::identity()));
    push_noise_line(
        &mut out,
        "  accelerometer_noise_density: ",
        nz.accel_noise_density,
        "  # [ m / s^2 / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "  accelerometer_random_walk: ",
        nz.accel_random_walk,
        "  # [ m / s^3 / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "  gyroscope_noise_density: ",
        nz.gyro_noise_density,
        "  # [ rad / s / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "  gyroscope_random_walk: ",
        nz.gyro_random_walk,
        "  # [ rad / s^2 / sqrt(Hz) ]",
    );
    let _ = writeln!(out, "  rostopic: /imu0");
    let _ = writeln!(out, "  time_offset: 0.0");
    let _ = writeln!(out, "  update_rate: {}", fmt_f64(imu_calib.rate_hz));
    let _ = writeln!(out, "  model: calibrated");
    write_file(imu, &out)
}
