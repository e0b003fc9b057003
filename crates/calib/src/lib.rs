//! Rig calibration types and IO: Kalibr YAML, Basalt JSON, EuRoC sensor.yaml.
//!
//! A [`Rig`] holds the cameras (model, resolution, `T_i_c`), the IMU noise model and the
//! camera–IMU time offset (`t_imu = t_cam + time_offset_ns`). Readers accept the files as Kalibr,
//! OpenVINS, EuRoC and Basalt ship them (OpenCV's `%YAML:1.0` directive included). Every error
//! names the file and the field, and the line where the YAML/JSON parser knows it. A camera model
//! or distortion the file names but rootvio lacks (`omni`, `fov`, `ucm`, ...) is an error.
//!
//! Writers print floats as shortest round-trip decimals, so write → load reproduces intrinsics and
//! noise bit for bit; transforms come back to within a few ulps (they pass through a rotation matrix
//! or a quaternion normalization).

mod basalt;
mod euroc;
mod kalibr;
#[cfg(test)]
mod tests;
mod yaml;

pub use basalt::{load_basalt_json, write_basalt_json};
pub use euroc::{load_euroc_sensor_yaml, write_euroc_imu_sensor_yaml, write_euroc_sensor_yaml};
pub use kalibr::{load_kalibr, write_kalibr};

use camera::{Camera, CameraModelKind};
use geometry::{SE3, SO3};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::path::{Path, PathBuf};

/// One calibrated camera of a rig.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalib {
    /// Name, e.g. "cam0".
    pub label: String,
    /// Intrinsics and distortion.
    pub camera: Camera<f64>,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// T_i_c: maps camera-frame points into the IMU frame.
    pub t_i_c: SE3<f64>,
    /// Frame rate if the file states it.
    pub rate_hz: Option<f64>,
}

/// IMU noise model and rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuCalib {
    /// Continuous-time noise densities.
    pub noise: imu::ImuNoise,
    /// Sample rate, Hz.
    pub rate_hz: f64,
}

/// A camera(-IMU) rig.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// Cameras in index order (cam0, cam1, ...).
    pub cameras: Vec<CameraCalib>,
    /// The IMU, if the calibration has one.
    pub imu: Option<ImuCalib>,
    /// Camera–IMU clock offset: t_imu = t_cam + time_offset_ns.
    pub time_offset_ns: i64,
}

/// A calibration file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file could not be opened, read or written.
    #[error("{}: {action}: {source}", .file.display())]
    Io {
        file: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    /// The text is not valid YAML/JSON (or does not have the expected shape).
    #[error("{}: malformed {format}{}: {msg}", loc(.file, *.line, *.column), in_field(.field))]
    Malformed {
        file: PathBuf,
        format: &'static str,
        line: Option<usize>,
        column: Option<usize>,
        /// The key nearest to the error, if known.
        field: Option<String>,
        msg: String,
    },
    /// A required field is absent.
    #[error("{}: missing field `{field}`", loc(.file, *.line, None))]
    MissingField {
        file: PathBuf,
        field: String,
        /// Line of the enclosing mapping, if known.
        line: Option<usize>,
    },
    /// A field has an invalid value.
    #[error("{}: field `{field}`: {msg}", loc(.file, *.line, None))]
    BadField {
        file: PathBuf,
        field: String,
        line: Option<usize>,
        msg: String,
    },
    /// The file names a camera model (or distortion) rootvio does not implement.
    #[error(
        "{}: field `{field}`: unsupported camera model `{model}` (rootvio implements pinhole-radtan, kb4/equidistant, ds, eucm)",
        loc(.file, *.line, None)
    )]
    UnsupportedModel {
        file: PathBuf,
        field: String,
        line: Option<usize>,
        model: String,
    },
    /// Files that do not go together.
    #[error("{}: {msg}", .file.display())]
    Mismatch { file: PathBuf, msg: String },
    /// The rig cannot be expressed in the target format.
    #[error("{}: cannot write {format}: {msg}", .file.display())]
    Unrepresentable {
        file: PathBuf,
        format: &'static str,
        msg: String,
    },
}

fn loc(file: &Path, line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!("{}:{l}:{c}", file.display()),
        (Some(l), None) => format!("{}:{l}", file.display()),
        _ => file.display().to_string(),
    }
}

fn in_field(field: &Option<String>) -> String {
    field
        .as_ref()
        .map(|f| format!(" (near field `{f}`)"))
        .unwrap_or_default()
}

/// Loads a rig calibration of either kind: Basalt JSON when the name ends in `.json` or the
/// content starts with `{`, else a Kalibr camchain YAML (with the Kalibr IMU YAML `imu`, if
/// given). Passing `imu` with a Basalt file is an error (Basalt JSON carries the IMU noise).
pub fn load_any(path: &Path, imu: Option<&Path>) -> Result<Rig, CalibError> {
    if !is_basalt_json(path)? {
        return load_kalibr(path, imu);
    }
    if let Some(imu) = imu {
        return Err(CalibError::Mismatch {
            file: imu.to_path_buf(),
            msg: format!(
                "a Kalibr IMU YAML goes with a Kalibr camchain, but {} is Basalt JSON (it holds the IMU noise itself)",
                path.display()
            ),
        });
    }
    load_basalt_json(path)
}

/// True when `path` is to be read as Basalt JSON: its name ends in `.json`, or its content
/// starts with `{` (a YAML camchain never does).
pub fn is_basalt_json(path: &Path) -> Result<bool, CalibError> {
    Ok(path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        || read_file(path)?.trim_start().starts_with('{'))
}

/// Largest image side accepted from a calibration, px (bounds the image buffers allocated).
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// Checks a `[width, height]` resolution: two sides, each in 1..=[`MAX_IMAGE_SIDE`].
pub(crate) fn check_resolution(res: &[u32]) -> Result<(), String> {
    if res.len() != 2 || res.contains(&0) {
        return Err(format!("expected [width, height] > 0, got {res:?}"));
    }
    if res.iter().any(|&v| v > MAX_IMAGE_SIDE) {
        return Err(format!(
            "resolution {res:?} is too large: each side must be at most {MAX_IMAGE_SIDE} px"
        ));
    }
    Ok(())
}

/// Tolerance on the orthonormality of a rotation read from a file (files print ~10 digits).
const ROTATION_TOL: f64 = 1e-6;

/// Where a value came from, for error messages.
#[derive(Clone, Debug)]
pub(crate) struct Ctx<'a> {
    pub file: &'a Path,
    pub field: String,
    pub line: Option<usize>,
}

impl Ctx<'_> {
    pub fn bad(&self, msg: impl Into<String>) -> CalibError {
        CalibError::BadField {
            file: self.file.to_path_buf(),
            field: one_line(self.field.clone()),
            line: self.line,
            msg: one_line(msg.into()),
        }
    }
}

/// A rigid transform from a rotation matrix and translation, checking that R is a rotation.
pub(crate) fn se3_from_rt(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    ctx: &Ctx,
) -> Result<SE3<f64>, CalibError> {
    if !r.iter().chain(t.iter()).all(|v| v.is_finite()) {
        return Err(ctx.bad("non-finite value"));
    }
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ROTATION_TOL || r.determinant() <= 0.0 {
        return Err(ctx.bad(format!(
            "rotation part is not a rotation (|RᵀR − I| = {err:.1e}, det = {:.6})",
            r.determinant()
        )));
    }
    Ok(SE3::new(SO3::from_matrix(r), *t))
}

/// A rigid transform from 4×4 row-major values.
pub(crate) fn se3_from_rows(rows: &[Vec<f64>], ctx: &Ctx) -> Result<SE3<f64>, CalibError> {
    if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
        return Err(ctx.bad(format!(
            "expected a 4×4 matrix, got {} rows of lengths {:?}",
            rows.len(),
            rows.iter().map(Vec::len).collect::<Vec<_>>()
        )));
    }
    let m = Matrix4::from_fn(|i, j| rows[i][j]);
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(ctx.bad(format!("last row must be [0, 0, 0, 1], got {last:?}")));
    }
    se3_from_rt(
        &m.fixed_view::<3, 3>(0, 0).into_owned(),
        &m.fixed_view::<3, 1>(0, 3).into_owned(),
        ctx,
    )
}

/// 4×4 rows of a transform.
pub(crate) fn se3_rows(t: &SE3<f64>) -> [[f64; 4]; 4] {
    let m = t.matrix();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Checks that two transforms agree (used for T_cam_imu vs T_imu_cam).
pub(crate) fn check_same_transform(
    a: &SE3<f64>,
    b: &SE3<f64>,
    ctx: &Ctx,
) -> Result<(), CalibError> {
    let d = a.inverse() * *b;
    let (rot, trans) = (d.r.log().norm(), d.t.norm());
    if rot > ROTATION_TOL || trans > ROTATION_TOL {
        return Err(ctx.bad(format!(
            "T_cam_imu and T_imu_cam are not inverses of each other (differ by {rot:.2e} rad, {trans:.2e} m)"
        )));
    }
    Ok(())
}

/// Camera from a Kalibr/EuRoC description: `camera_model`, `distortion_model`, `intrinsics`,
/// distortion coefficients. Kalibr orders ds as [xi, alpha, fu, fv, pu, pv] and eucm as
/// [alpha, beta, fu, fv, pu, pv].
#[allow(clippy::too_many_arguments)]
pub(crate) fn camera_from_kalibr(
    camera_model: &str,
    distortion_model: &str,
    intrinsics: &[f64],
    coeffs: &[f64],
    ctx_model: &Ctx,
    ctx_dist: &Ctx,
    ctx_intr: &Ctx,
    ctx_coeffs: &Ctx,
) -> Result<Camera<f64>, CalibError> {
    let unsupported = |ctx: &Ctx, model: String| CalibError::UnsupportedModel {
        file: ctx.file.to_path_buf(),
        field: ctx.field.clone(),
        line: ctx.line,
        model: one_line(model),
    };
    let cm = camera_model.trim().to_ascii_lowercase();
    let dm = distortion_model.trim().to_ascii_lowercase();
    let need = |ctx: &Ctx, v: &[f64], n: usize| -> Result<(), CalibError> {
        if v.len() != n {
            return Err(ctx.bad(format!(
                "expected {n} values for {cm}/{dm}, got {}",
                v.len()
            )));
        }
        Ok(())
    };
    let (kind, p): (CameraModelKind, Vec<f64>) = match cm.as_str() {
        "pinhole" => {
            need(ctx_intr, intrinsics, 4)?;
            match dm.as_str() {
                "radtan" | "radial-tangential" | "plumb_bob" => {
                    need(ctx_coeffs, coeffs, 4)?;
                    (
                        CameraModelKind::PinholeRadtan,
                        [intrinsics, coeffs].concat(),
                    )
                }
                "equidistant" | "equi" | "kannala-brandt" | "kb4" => {
                    need(ctx_coeffs, coeffs, 4)?;
                    (
                        CameraModelKind::KannalaBrandt4,
                        [intrinsics, coeffs].concat(),
                    )
                }
                // An undistorted pinhole is exactly radtan with zero coefficients.
                "none" | "" => {
                    need(ctx_coeffs, coeffs, 0).or_else(|e| {
                        if coeffs.iter().all(|c| *c == 0.0) {
                            Ok(())
                        } else {
                            Err(e)
                        }
                    })?;
                    (
                        CameraModelKind::PinholeRadtan,
                        [intrinsics, &[0.0; 4]].concat(),
                    )
                }
                other => return Err(unsupported(ctx_dist, format!("pinhole-{other}"))),
            }
        }
        "ds" | "eucm" => {
            if !(dm == "none" || dm.is_empty()) {
                return Err(unsupported(ctx_dist, format!("{cm}-{dm}")));
            }
            need(ctx_intr, intrinsics, 6)?;
            let kind = if cm == "ds" {
                CameraModelKind::DoubleSphere
            } else {
                CameraModelKind::Eucm
            };
            let i = intrinsics;
            (kind, vec![i[2], i[3], i[4], i[5], i[0], i[1]])
        }
        other => return Err(unsupported(ctx_model, other.to_string())),
    };
    Camera::from_params(kind, &p).map_err(|e| ctx_intr.bad(e.to_string()))
}

/// Kalibr description of a camera: (camera_model, distortion_model, intrinsics, coefficients).
pub(crate) fn camera_to_kalibr(
    cam: &Camera<f64>,
) -> (&'static str, &'static str, Vec<f64>, Vec<f64>) {
    let p = cam.params();
    match cam.kind() {
        CameraModelKind::PinholeRadtan => ("pinhole", "radtan", p[..4].to_vec(), p[4..].to_vec()),
        CameraModelKind::KannalaBrandt4 => {
            ("pinhole", "equidistant", p[..4].to_vec(), p[4..].to_vec())
        }
        CameraModelKind::DoubleSphere => (
            "ds",
            "none",
            vec![p[4], p[5], p[0], p[1], p[2], p[3]],
            vec![],
        ),
        CameraModelKind::Eucm => (
            "eucm",
            "none",
            vec![p[4], p[5], p[0], p[1], p[2], p[3]],
            vec![],
        ),
    }
}

/// Formats a float as a shortest round-trip decimal that YAML and JSON parse back exactly.
pub(crate) fn fmt_f64(v: f64) -> String {
    let s = format!("{v:?}");
    // Rust's Debug gives "1e-5" / "1.0"; YAML 1.1 readers (OpenCV) want a dot in the mantissa.
    match s.split_once('e') {
        Some((m, e)) if !m.contains('.') => format!("{m}.0e{e}"),
        _ => s,
    }
}

/// Appends one YAML noise line `{key}{value}{unit}` (key with its indent and `: `, unit with its
/// spacing and `# [ .. ]` comment), the value written by [`fmt_f64`].
pub(crate) fn push_noise_line(out: &mut String, key: &str, value: f64, unit: &str) {
    out.push_str(key);
    out.push_str(&fmt_f64(value));
    out.push_str(unit);
    out.push('\n');
}

/// "[a, b, c]" with round-trip floats.
pub(crate) fn fmt_list(v: &[f64]) -> String {
    format!(
        "[{}]",
        v.iter().map(|x| fmt_f64(*x)).collect::<Vec<_>>().join(", ")
    )
}

pub(crate) fn write_file(path: &Path, text: &str) -> Result<(), CalibError> {
    std::fs::write(path, text).map_err(|source| CalibError::Io {
        file: path.to_path_buf(),
        action: "cannot write",
        source,
    })
}

/// Escapes control characters (a `\r` in a key near a syntax error, a quoted "\n" in a model
/// name) so that a message quoting file content stays one line.
pub(crate) fn one_line(s: String) -> String {
    if !s.chars().any(char::is_control) {
        return s;
    }
    s.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

pub(crate) fn read_file(path: &Path) -> Result<String, CalibError> {
    let bytes = std::fs::read(path).map_err(|source| CalibError::Io {
        file: path.to_path_buf(),
        action: "cannot read",
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| {
        // name the line and column of the first bad byte, as for a syntax error
        let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line_start = good.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        CalibError::Malformed {
            file: path.to_path_buf(),
            format: "text",
            line: Some(good.iter().filter(|&&b| b == b'\n').count() + 1),
            column: Some(good.len() - line_start + 1),
            field: None,
            msg: "invalid UTF-8".into(),
        }
    })
}

/// Seconds (as files store offsets) to integer nanoseconds.
pub(crate) fn secs_to_ns(s: f64, ctx: &Ctx) -> Result<i64, CalibError> {
    let ns = (s * 1e9).round();
    if !ns.is_finite() || ns.abs() > 9.0e18 {
        return Err(ctx.bad(format!("time offset {s} s out of range")));
    }
    Ok(ns as i64)
}
