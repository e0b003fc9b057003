//! EuRoC / TUM-VI (ASL layout) `mav0/camN/sensor.yaml` and `mav0/imu0/sensor.yaml`.
//!
//! `T_BS` maps sensor-frame points into the body frame. With an IMU file,
//! `T_i_c = T_BS(imu)⁻¹ · T_BS(cam)`; without one the body frame is taken as the IMU frame (EuRoC's
//! own convention: its imu0 `T_BS` is the identity).

use crate::yaml::{Field, opt, parse, req};
use crate::{
    CalibError, CameraCalib, Ctx, ImuCalib, Rig, camera_from_kalibr, camera_to_kalibr, fmt_f64,
    fmt_list, push_noise_line, read_file, se3_from_rows, se3_rows, write_file,
};
use geometry::SE3;
use serde::Deserialize;
use serde_saphyr::Spanned;
use std::fmt::Write as _;
use std::path::Path;

#[derive(Clone, Deserialize)]
struct OpencvMatrix {
    #[serde(default)]
    rows: Field<usize>,
    #[serde(default)]
    cols: Field<usize>,
    #[serde(default)]
    data: Field<Vec<f64>>,
}

#[derive(Deserialize)]
struct SensorYaml {
    #[serde(default)]
    sensor_type: Field<String>,
    #[serde(rename = "T_BS", default)]
    t_bs: Field<OpencvMatrix>,
    #[serde(default)]
    rate_hz: Field<f64>,
    // camera
    #[serde(default)]
    resolution: Field<Vec<u32>>,
    #[serde(default)]
    camera_model: Field<String>,
    #[serde(default)]
    intrinsics: Field<Vec<f64>>,
    #[serde(default)]
    distortion_model: Field<String>,
    #[serde(default)]
    distortion_coefficients: Field<Vec<f64>>,
    // imu
    #[serde(default)]
    gyroscope_noise_density: Field<f64>,
    #[serde(default)]
    gyroscope_random_walk: Field<f64>,
    #[serde(default)]
    accelerometer_noise_density: Field<f64>,
    #[serde(default)]
    accelerometer_random_walk: Field<f64>,
}

fn load(path: &Path, expected_type: &str) -> Result<SensorYaml, CalibError> {
    let s: Spanned<SensorYaml> = parse(path, &read_file(path)?)?;
    let (t, ctx) = req(path, "", "sensor_type", None, &s.value.sensor_type)?;
    if t.trim() != expected_type {
        return Err(ctx.bad(format!("expected `{expected_type}`, got `{t}`")));
    }
    Ok(s.value)
}

/// T_BS of a sensor (rows × cols = 4 × 4, row-major `data`).
fn t_bs(path: &Path, s: &SensorYaml) -> Result<SE3<f64>, CalibError> {
    let (m, ctx) = req(path, "", "T_BS", None, &s.t_bs)?;
    let (rows, _) = req(path, "T_BS", "rows", ctx.line, &m.rows)?;
    let (cols, _) = req(path, "T_BS", "cols", ctx.line, &m.cols)?;
    let (data, dctx) = req(path, "T_BS", "data", ctx.line, &m.data)?;
    if rows != 4 || cols != 4 || data.len() != 16 {
        return Err(dctx.bad(format!(
            "expected a 4×4 matrix, got rows {rows}, cols {cols}, {} values",
            data.len()
        )));
    }
    let rows: Vec<Vec<f64>> = data.chunks(4).map(<[f64]>::to_vec).collect();
    se3_from_rows(&rows, &dctx)
}

fn positive(path: &Path, name: &str, f: &Field<f64>, allow_zero: bool) -> Result<f64, CalibError> {
    let (v, ctx) = req(path, "", name, None, f)?;
    if !(v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0))) {
        return Err(ctx.bad(format!(
            "must be finite and {}, got {v}",
            if allow_zero { "≥ 0" } else { "> 0" }
        )));
    }
    Ok(v)
}

fn load_imu(path: &Path) -> Result<(ImuCalib, SE3<f64>), CalibError> {
    let s = load(path, "imu")?;
    let noise = imu::ImuNoise {
        gyro_noise_density: positive(
            path,
            "gyroscope_noise_density",
            &s.gyroscope_noise_density,
            true,
        )?,
        gyro_random_walk: positive(
            path,
            "gyroscope_random_walk",
            &s.gyroscope_random_walk,
            true,
        )?,
        accel_noise_density: positive(
            path,
            "accelerometer_noise_density",
            &s.accelerometer_noise_density,
            true,
        )?,
        accel_random_walk: positive(
            path,
            "accelerometer_random_walk",
            &s.accelerometer_random_walk,
            true,
        )?,
    };
    let rate_hz = positive(path, "rate_hz", &s.rate_hz, false)?;
    Ok((ImuCalib { noise, rate_hz }, t_bs(path, &s)?))
}

/// Label of a camera file: its directory name (`cam0` in `mav0/cam0/sensor.yaml`), else `camN`.
fn label_of(path: &Path, i: usize) -> String {
    path.parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str())
        .filter(|n| n.starts_with("cam"))
        .map_or_else(|| format!("cam{i}"), str::to_string)
}

fn load_camera(path: &Path, i: usize, t_b_i: &SE3<f64>) -> Result<CameraCalib, CalibError> {
    let s = load(path, "camera")?;
    let (cm, ctx_cm) = req(path, "", "camera_model", None, &s.camera_model)?;
    let (intr, ctx_intr) = req(path, "", "intrinsics", None, &s.intrinsics)?;
    let (res, ctx_res) = req(path, "", "resolution", None, &s.resolution)?;
    let (dm, ctx_dm) =
        opt(path, "", "distortion_model", &s.distortion_model).unwrap_or_else(|| {
            (
                "none".into(),
                Ctx {
                    file: path,
                    field: "distortion_model".into(),
                    line: None,
                },
            )
        });
    let (coeffs, ctx_coeffs) = match opt(
        path,
        "",
        "distortion_coefficients",
        &s.distortion_coefficients,
    ) {
        Some(v) => v,
        None if dm.trim().eq_ignore_ascii_case("none") => (
            vec![],
            Ctx {
                file: path,
                field: "distortion_coefficients".into(),
                line: None,
            },
        ),
        None => {
            return Err(CalibError::MissingField {
                file: path.to_path_buf(),
                field: "distortion_coefficients".into(),
                line: None,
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
    let rate_hz = match s.rate_hz {
        Some(_) => Some(positive(path, "rate_hz", &s.rate_hz, false)?),
        None => None,
    };
    Ok(CameraCalib {
        label: label_of(path, i),
        camera,
        width: res[0],
        height: res[1],
        t_i_c: t_b_i.inverse() * t_bs(path, &s)?,
        rate_hz,
    })
}

/// Loads EuRoC/TUM-VI `sensor.yaml` files: one per camera, plus the IMU's (optional).
pub fn load_euroc_sensor_yaml(cams: &[&Path], imu: Option<&Path>) -> Result<Rig, CalibError> {
    let (imu, t_b_i) = match imu {
        Some(p) => {
            let (c, t) = load_imu(p)?;
            (Some(c), t)
        }
        None => (None, SE3::identity()),
    };
    let cameras = cams
        .iter()
        .enumerate()
        .map(|(i, p)| load_camera(p, i, &t_b_i))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Rig {
        cameras,
        imu,
        time_offset_ns: 0,
    })
}

fn push_t_bs(out: &mut String, t: &SE3<f64>) {
    let rows = se3_rows(t);
    let vals: Vec<String> = rows
        .iter()
        .map(|r| fmt_list(r).trim_matches(['[', ']']).to_string())
        .collect();
    let _ = writeln!(
        out,
        "T_BS:\n  cols: 4\n  rows: 4\n  data: [{},\n         {},\n         {},\n         {}]",
        vals[0], vals[1], vals[2], vals[3]
    );
}

/// Writes a camera `sensor.yaml` (body frame = IMU frame, so `T_BS = T_i_c`). ds/eucm cameras use
/// Kalibr's spelling (`camera_model: ds`, intrinsics [xi, alpha, fu, fv, pu, pv]).
pub fn write_euroc_sensor_yaml(cam: &CameraCalib, path: &Path) -> Result<(), CalibError> {
    let (cm, dm, intr, coeffs) = camera_to_kalibr(&cam.camera);
    let dm = if dm == "radtan" {
        "radial-tangential"
    } else {
        dm
    };
    let mut out = format!(
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: {} (written by rootvio)\n\n# Sensor extrinsics wrt. the body-frame.\n",
        cam.label
    );
    push_t_bs(&mut out, &cam.t_i_c);
    out.push_str("\n# Camera specific definitions.\n");
    if let Some(r) = cam.rate_hz {
        let _ = writeln!(out, "rate_hz: {}", fmt_f64(r));
    }
    let _ = writeln!(out, "resolution: [{}, {}]", cam.width, cam.height);
    let _ = writeln!(out, "camera_model: {cm}");
    let _ = writeln!(out, "intrinsics: {}", fmt_list(&intr));
    let _ = writeln!(out, "distortion_model: {dm}");
    let _ = writeln!(out, "distortion_coefficients: {}", fmt_list(&coeffs));
    write_file(path, &out)
}

/// Writes an IMU `sensor.yaml` (`T_BS` = identity: the IMU is the body).
pub fn write_euroc_imu_sensor_yaml(imu: &ImuCalib, path: &Path) -> Result<(), CalibError> {
    let mut out = String::from(
        "%YAML:1.0\n#Default imu sensor yaml file\nsensor_type: imu\ncomment: written by rootvio\n\n# Sensor extrinsics wrt. the body-frame.\n",
    );
    push_t_bs(&mut out, &SE3::identity());
    let _ = writeln!(out, "rate_hz: {}\n", fmt_f64(imu.rate_hz));
    out.push_str("# inertial sensor noise model parameters (static)\n");
    let n = &imu.noise;
    push_noise_line(
        &mut out,
        "gyroscope_noise_density: ",
        n.gyro_noise_density,
        "     # [ rad / s / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "gyroscope_random_walk: ",
        n.gyro_random_walk,
        "       # [ rad / s^2 / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "accelerometer_noise_density: ",
        n.accel_noise_density,
        " # [ m / s^2 / sqrt(Hz) ]",
    );
    push_noise_line(
        &mut out,
        "accelerometer_random_walk: ",
        n.accel_random_walk,
        "   # [ m / s^3 / sqrt(Hz) ]",
    );
    write_file(path, &out)
}
