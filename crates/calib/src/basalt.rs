//! Basalt calibration JSON (cereal layout, top key `value0`).
//!
//! Read: `T_imu_cam` (camera → IMU, `px py pz qx qy qz qw`), `intrinsics` (`camera_type` pinhole,
//! pinhole-radtan8 with k3..k6 = 0, kb4, ds, eucm), `resolution`, `imu_update_rate`,
//! `{accel,gyro}_{noise,bias}_std` (continuous-time densities, equal on the three axes),
//! `cam_time_offset_ns` (t_imu = t_cam + offset). Not represented in a [`Rig`] and therefore not
//! read: `vignette`, `calib_accel_bias` / `calib_gyro_bias` (initial bias and IMU intrinsics), the
//! mocap fields; the writer emits neutral values for them (no vignetting, zero bias, identity).

use crate::{CalibError, CameraCalib, ImuCalib, Rig, fmt_f64, read_file, write_file};
use camera::{Camera, CameraModelKind};
use geometry::{SE3, SO3};
use nalgebra::Vector3;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

#[derive(Deserialize)]
struct File {
    value0: Option<Calib>,
}

#[derive(Deserialize)]
#[allow(non_snake_case)]
struct Calib {
    T_imu_cam: Option<Vec<Pose>>,
    intrinsics: Option<Vec<Intrinsics>>,
    resolution: Option<Vec<Vec<u32>>>,
    imu_update_rate: Option<f64>,
    accel_noise_std: Option<Vec<f64>>,
    gyro_noise_std: Option<Vec<f64>>,
    accel_bias_std: Option<Vec<f64>>,
    gyro_bias_std: Option<Vec<f64>>,
    cam_time_offset_ns: Option<i64>,
}

#[derive(Deserialize)]
struct Pose {
    px: Option<f64>,
    py: Option<f64>,
    pz: Option<f64>,
    qx: Option<f64>,
    qy: Option<f64>,
    qz: Option<f64>,
    qw: Option<f64>,
}

#[derive(Deserialize)]
struct Intrinsics {
    camera_type: Option<String>,
    intrinsics: Option<BTreeMap<String, f64>>,
}

fn missing(path: &Path, field: String) -> CalibError {
    CalibError::MissingField {
        file: path.to_path_buf(),
        field,
        line: None,
    }
}

fn bad(path: &Path, field: String, msg: String) -> CalibError {
    CalibError::BadField {
        file: path.to_path_buf(),
        field,
        line: None,
        msg,
    }
}

fn pose(path: &Path, i: usize, p: &Pose) -> Result<SE3<f64>, CalibError> {
    let f = |name: &str, v: Option<f64>| -> Result<f64, CalibError> {
        let field = format!("value0.T_imu_cam[{i}].{name}");
        let v = v.ok_or_else(|| missing(path, field.clone()))?;
        if !v.is_finite() {
            return Err(bad(path, field, format!("not finite: {v}")));
        }
        Ok(v)
    };
    let t = Vector3::new(f("px", p.px)?, f("py", p.py)?, f("pz", p.pz)?);
    let q = [
        f("qw", p.qw)?,
        f("qx", p.qx)?,
        f("qy", p.qy)?,
        f("qz", p.qz)?,
    ];
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (n - 1.0).abs() > 1e-6 {
        return Err(bad(
            path,
            format!("value0.T_imu_cam[{i}]"),
            format!("quaternion norm {n} is not 1"),
        ));
    }
    Ok(SE3::new(SO3::from_wxyz(q[0], q[1], q[2], q[3]), t))
}

fn camera(path: &Path, i: usize, c: &Intrinsics) -> Result<Camera<f64>, CalibError> {
    let field = format!("value0.intrinsics[{i}]");
    let ty = c
        .camera_type
        .as_deref()
        .ok_or_else(|| missing(path, format!("{field}.camera_type")))?;
    let m = c
        .intrinsics
        .as_ref()
        .ok_or_else(|| missing(path, format!("{field}.intrinsics")))?;
    let get = |names: &[&str]| -> Result<Vec<f64>, CalibError> {
        names
            .iter()
            .map(|n| {
                m.get(*n)
                    .copied()
                    .ok_or_else(|| missing(path, format!("{field}.intrinsics.{n}")))
            })
            .collect()
    };
    let (kind, p) = match ty {
        "pinhole" => {
            let mut p = get(&["fx", "fy", "cx", "cy"])?;
            p.extend([0.0; 4]);
            (CameraModelKind::PinholeRadtan, p)
        }
        "pinhole-radtan8" => {
            let p = get(&["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"])?;
            let rational = get(&["k3", "k4", "k5", "k6"])?;
            if rational.iter().any(|v| *v != 0.0) {
                return Err(CalibError::UnsupportedModel {
                    file: path.to_path_buf(),
                    field: format!("{field}.camera_type"),
                    line: None,
                    model: format!(
                        "pinhole-radtan8 with rational coefficients k3..k6 = {rational:?}"
                    ),
                });
            }
            (CameraModelKind::PinholeRadtan, p)
        }
        "kb4" => (
            CameraModelKind::KannalaBrandt4,
            get(&["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"])?,
        ),
        "ds" => (
            CameraModelKind::DoubleSphere,
            get(&["fx", "fy", "cx", "cy", "xi", "alpha"])?,
        ),
        "eucm" => (
            CameraModelKind::Eucm,
            get(&["fx", "fy", "cx", "cy", "alpha", "beta"])?,
        ),
        other => {
            return Err(CalibError::UnsupportedModel {
                file: path.to_path_buf(),
                field: format!("{field}.camera_type"),
                line: None,
                model: crate::one_line(other.to_string()),
            });
        }
    };
    Camera::from_params(kind, &p)
        .map_err(|e| bad(path, format!("{field}.intrinsics"), e.to_string()))
}

/// An isotropic density from a Basalt 3-vector.
fn iso(path: &Path, name: &str, v: &Option<Vec<f64>>) -> Result<f64, CalibError> {
    let field = format!("value0.{name}");
    let v = v.as_ref().ok_or_else(|| missing(path, field.clone()))?;
    if v.len() != 3 || !v.iter().all(|x| x.is_finite() && *x >= 0.0) {
        return Err(bad(
            path,
            field,
            format!("expected 3 finite values ≥ 0, got {v:?}"),
        ));
    }
    if v[1] != v[0] || v[2] != v[0] {
        return Err(bad(
            path,
            field,
            format!("per-axis values differ ({v:?}); rootvio's IMU noise is isotropic"),
        ));
    }
    Ok(v[0])
}

/// Loads a Basalt calibration JSON.
pub fn load_basalt_json(path: &Path) -> Result<Rig, CalibError> {
    let text = read_file(path)?;
    let f: File = serde_json::from_str(&text).map_err(|e| CalibError::Malformed {
        file: path.to_path_buf(),
        format: "JSON",
        line: (e.line() > 0).then_some(e.line()),
        column: (e.column() > 0).then_some(e.column()),
        field: None,
        msg: {
            let s = e.to_string();
            // serde_json appends " at line L column C"; we print the position ourselves.
            crate::one_line(s.split(" at line ").next().unwrap_or(&s).to_string())
        },
    })?;
    let c = f.value0.ok_or_else(|| missing(path, "value0".into()))?;
    let poses = c
        .T_imu_cam
        .as_ref()
        .ok_or_else(|| missing(path, "value0.T_imu_cam".into()))?;
    let intr = c
        .intrinsics
        .as_ref()
        .ok_or_else(|| missing(path, "value0.intrinsics".into()))?;
    let res = c
        .resolution
        .as_ref()
        .ok_or_else(|| missing(path, "value0.resolution".into()))?;
    if intr.len() != poses.len() || res.len() != poses.len() {
        return Err(bad(
            path,
            "value0".into(),
            format!(
                "T_imu_cam, intrinsics and resolution list {}, {} and {} cameras",
                poses.len(),
                intr.len(),
                res.len()
            ),
        ));
    }
    let mut cameras = Vec::with_capacity(poses.len());
    for (i, ((p, ci), r)) in poses.iter().zip(intr).zip(res).enumerate() {
        crate::check_resolution(r).map_err(|m| bad(path, format!("value0.resolution[{i}]"), m))?;
        cameras.push(CameraCalib {
            label: format!("cam{i}"),
            camera: camera(path, i, ci)?,
            width: r[0],
            height: r[1],
            t_i_c: pose(path, i, p)?,
            rate_hz: None,
        });
    }
    let imu_fields = [
        &c.accel_noise_std,
        &c.gyro_noise_std,
        &c.accel_bias_std,
        &c.gyro_bias_std,
    ];
    let imu = if c.imu_update_rate.is_none() && imu_fields.iter().all(|f| f.is_none()) {
        None
    } else {
        let rate_hz = c
            .imu_update_rate
            .ok_or_else(|| missing(path, "value0.imu_update_rate".into()))?;
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(bad(
                path,
                "value0.imu_update_rate".into(),
                format!("must be > 0, got {rate_hz}"),
            ));
        }
        Some(ImuCalib {
            noise: imu::ImuNoise {
                gyro_noise_density: iso(path, "gyro_noise_std", &c.gyro_noise_std)?,
                gyro_random_walk: iso(path, "gyro_bias_std", &c.gyro_bias_std)?,
                accel_noise_density: iso(path, "accel_noise_std", &c.accel_noise_std)?,
                accel_random_walk: iso(path, "accel_bias_std", &c.accel_bias_std)?,
            },
            rate_hz,
        })
    };
    Ok(Rig {
        cameras,
        imu,
        time_offset_ns: c.cam_time_offset_ns.unwrap_or(0),
    })
}

fn json_pose(t: &SE3<f64>) -> String {
    let [w, x, y, z] = t.r.wxyz();
    format!(
        "{{\"px\": {}, \"py\": {}, \"pz\": {}, \"qx\": {}, \"qy\": {}, \"qz\": {}, \"qw\": {}}}",
        fmt_f64(t.t.x),
        fmt_f64(t.t.y),
        fmt_f64(t.t.z),
        fmt_f64(x),
        fmt_f64(y),
        fmt_f64(z),
        fmt_f64(w)
    )
}

fn json_camera(cam: &Camera<f64>) -> String {
    let p = cam.params();
    let kind = cam.kind();
    let names = kind.param_names();
    let (ty, extra): (&str, &[(&str, f64)]) = match kind {
        CameraModelKind::PinholeRadtan if p[4..].iter().all(|v| *v == 0.0) => ("pinhole", &[]),
        // Basalt's radtan is the 8-coefficient rational model; k3..k6 = 0 makes it ours.
        // rpmax = 0: no extra validity radius.
        CameraModelKind::PinholeRadtan => (
            "pinhole-radtan8",
            &[
                ("k3", 0.0),
                ("k4", 0.0),
                ("k5", 0.0),
                ("k6", 0.0),
                ("rpmax", 0.0),
            ],
        ),
        CameraModelKind::KannalaBrandt4 => ("kb4", &[]),
        CameraModelKind::DoubleSphere => ("ds", &[]),
        CameraModelKind::Eucm => ("eucm", &[]),
    };
    let n = if ty == "pinhole" { 4 } else { names.len() };
    let mut fields: Vec<String> = (0..n)
        .map(|i| format!("\"{}\": {}", names[i], fmt_f64(p[i])))
        .collect();
    fields.extend(
        extra
            .iter()
            .map(|(k, v)| format!("\"{k}\": {}", fmt_f64(*v))),
    );
    format!(
        "{{\"camera_type\": \"{ty}\", \"intrinsics\": {{{}}}}}",
        fields.join(", ")
    )
}

/// Writes a Basalt calibration JSON. Without an IMU the IMU keys are omitted (Basalt itself needs
/// them; rootvio's reader then yields `imu: None`).
pub fn write_basalt_json(rig: &Rig, path: &Path) -> Result<(), CalibError> {
    let join = |v: Vec<String>| v.join(",\n        ");
    let mut out = String::from("{\n    \"value0\": {\n");
    let _ = writeln!(
        out,
        "        \"T_imu_cam\": [\n        {}\n        ],",
        join(rig.cameras.iter().map(|c| json_pose(&c.t_i_c)).collect())
    );
    let _ = writeln!(
        out,
        "        \"intrinsics\": [\n        {}\n        ],",
        join(rig.cameras.iter().map(|c| json_camera(&c.camera)).collect())
    );
    let _ = writeln!(
        out,
        "        \"resolution\": [{}],",
        rig.cameras
            .iter()
            .map(|c| format!("[{}, {}]", c.width, c.height))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(out, "        \"vignette\": [],");
    if let Some(imu) = &rig.imu {
        let v3 = |v: f64| format!("[{0}, {0}, {0}]", fmt_f64(v));
        let n = &imu.noise;
        let _ = writeln!(
            out,
            "        \"calib_accel_bias\": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],"
        );
        let _ = writeln!(
            out,
            "        \"calib_gyro_bias\": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],"
        );
        let _ = writeln!(
            out,
            "        \"imu_update_rate\": {},",
            fmt_f64(imu.rate_hz)
        );
        let _ = writeln!(
            out,
            "        \"accel_noise_std\": {},",
            v3(n.accel_noise_density)
        );
        let _ = writeln!(
            out,
            "        \"gyro_noise_std\": {},",
            v3(n.gyro_noise_density)
        );
        let _ = writeln!(
            out,
            "        \"accel_bias_std\": {},",
            v3(n.accel_random_walk)
        );
        let _ = writeln!(
            out,
            "        \"gyro_bias_std\": {},",
            v3(n.gyro_random_walk)
        );
    }
    let id = "{\"px\": 0.0, \"py\": 0.0, \"pz\": 0.0, \"qx\": 0.0, \"qy\": 0.0, \"qz\": 0.0, \"qw\": 1.0}";
    let _ = writeln!(
        out,
        "        \"T_mocap_world\": {id},\n        \"T_imu_marker\": {id},"
    );
    let _ = writeln!(
        out,
        "        \"mocap_time_offset_ns\": 0,\n        \"mocap_to_imu_offset_ns\": 0,"
    );
    let _ = writeln!(
        out,
        "        \"cam_time_offset_ns\": {}\n    }}\n}}",
        rig.time_offset_ns
    );
    write_file(path, &out)
}
