//! Stamped trajectories (`T_w_b` over time, optional covariances) and their file formats.
//!
//! Formats: TUM (`t tx ty tz qx qy qz qw`, seconds), EuRoC ground-truth csv (ns; 8-column
//! pose-only or the 17-column navigation state), KITTI poses (3×4 row-major, with an optional
//! times file), OpenVINS 20-column estimate (pose + upper triangles of the orientation and
//! position covariances), and OpenVINS's 22-column `[θ, p]` 6×6 covariance file.
//!
//! Readers stream line by line and reject malformed lines, NaN/inf, zero-norm quaternions and
//! unsorted or duplicate time stamps with an error naming file and line. Time stamps in seconds
//! are parsed from the decimal string exactly to integer ns. Writers print every f64 with its
//! shortest round-trip representation and times with 9 decimals, so a written file reads back
//! to the same poses (bit-identical for TUM, EuRoC and OpenVINS; KITTI stores matrices, so its
//! quaternions come back to ~1e-16).

mod read;
mod text;
mod write;

pub use read::{
    find_kitti_times, for_each_openvins, kitti_times_candidates, read_auto, read_euroc,
    read_euroc_states, read_kitti, read_kitti_at_rate, read_openvins, read_openvins_cov6, read_tum,
    read_tum_with_cov6, sniff_format,
};
pub use text::{format_seconds, parse_seconds_ns};
pub use write::{
    Cov6Writer, PoseWriter, write_euroc, write_euroc_states, write_kitti, write_openvins,
    write_openvins_cov6, write_tum,
};

use geometry::SE3;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// One pose of a body frame in the world, `T_w_b`, at `t_ns`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// Time stamp, ns.
    pub t_ns: i64,
    /// Pose T_w_b.
    pub pose: SE3<f64>,
}

/// 3×3 orientation and position covariance of one pose.
///
/// Orientation (rad²) is that of the body-frame error θ with `R_true = R_est Exp(θ)` (OpenVINS's
/// JPL error of q_GtoI, `R_GtoI_true = Exp(−θ) R_GtoI_est`); position (m²) that of
/// `p_true − p_est` in the world frame.
pub type PoseCov = ([[f64; 3]; 3], [[f64; 3]; 3]);

/// A trajectory: poses in time order, optionally with 3×3 orientation and position covariances
/// (see [`PoseCov`] for their frames).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Poses, strictly increasing in time.
    pub poses: Vec<StampedPose>,
    /// Optional per-pose (orientation, position) covariances, same length as `poses`.
    pub cov: Option<Vec<PoseCov>>,
}

impl Trajectory {
    /// A trajectory without covariances.
    pub fn from_poses(poses: Vec<StampedPose>) -> Self {
        Self { poses, cov: None }
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Duration from first to last pose, seconds (0 for fewer than two poses).
    pub fn duration_s(&self) -> f64 {
        match (self.poses.first(), self.poses.last()) {
            (Some(a), Some(b)) => (b.t_ns - a.t_ns) as f64 * 1e-9,
            _ => 0.0,
        }
    }

    /// Path length (sum of distances between consecutive positions), metres.
    pub fn length_m(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].pose.t - w[0].pose.t).norm())
            .sum()
    }
}

/// One row of an EuRoC ground-truth csv: pose, velocity and IMU biases at `t_ns`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavStateRecord {
    /// Time stamp, ns.
    pub t_ns: i64,
    /// Pose T_w_i (IMU in world).
    pub pose: SE3<f64>,
    /// Velocity of the IMU in the world, m/s.
    pub vel: Vector3<f64>,
    /// Gyroscope bias, rad/s.
    pub bias_gyro: Vector3<f64>,
    /// Accelerometer bias, m/s².
    pub bias_accel: Vector3<f64>,
}

/// A 6×6 covariance of `[θ, p]` (OpenVINS order) at `t_ns`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedCov6 {
    /// Time stamp, ns.
    pub t_ns: i64,
    /// Full symmetric 6×6 covariance, rows/cols `[θx θy θz px py pz]`.
    pub cov: [[f64; 6]; 6],
}

impl StampedCov6 {
    /// The two 3×3 diagonal blocks (marginal orientation and position covariances).
    pub fn marginals(&self) -> PoseCov {
        let mut o = [[0.0; 3]; 3];
        let mut p = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                o[r][c] = self.cov[r][c];
                p[r][c] = self.cov[r + 3][c + 3];
            }
        }
        (o, p)
    }
}

/// Trajectory file formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `t tx ty tz qx qy qz qw`, t in seconds, space separated.
    Tum,
    /// EuRoC csv `t_ns, px, py, pz, qw, qx, qy, qz[, v, bg, ba]`.
    Euroc,
    /// KITTI: 12 numbers per line (3×4 row-major `[R | t]`), no time.
    Kitti,
    /// OpenVINS: TUM columns plus the upper triangles of the orientation and position
    /// covariances (20 columns; 8 without covariance).
    OpenVins,
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Format::Tum => "tum",
            Format::Euroc => "euroc",
            Format::Kitti => "kitti",
            Format::OpenVins => "openvins",
        })
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "tum" => Ok(Format::Tum),
            "euroc" | "csv" => Ok(Format::Euroc),
            "kitti" => Ok(Format::Kitti),
            "openvins" | "ov" => Ok(Format::OpenVins),
            _ => Err(format!(
                "unknown trajectory format '{s}' (tum, euroc, kitti, openvins)"
            )),
        }
    }
}

/// Errors of the trajectory readers and writers; every one names the file.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A line could not be parsed or violates the format.
    #[error("{path}:{line}: {msg}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A whole-file problem (empty, unknown format, count mismatch).
    #[error("{path}: {msg}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// KITTI poses without a times file, none found beside them.
    #[error(
        "{path}: KITTI poses carry no time stamps and no times file was found (looked for \
         {looked}); pass the times file (one time in seconds per pose) or ask for a fixed rate"
    )]
    NoKittiTimes {
        /// The poses file.
        path: PathBuf,
        /// The places looked at, comma separated.
        looked: String,
    },
}

impl TrajectoryError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn parse(path: &Path, line: usize, msg: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            msg: one_line(msg.into()),
        }
    }
    pub(crate) fn file(path: &Path, msg: impl Into<String>) -> Self {
        Self::File {
            path: path.to_path_buf(),
            msg: one_line(msg.into()),
        }
    }
}

/// Escapes control characters (a `\r` inside a field, a newline in an MCAP topic name) so
/// that a message quoting file content stays one line. Shared by the readers' error types
/// (`datasets` calls it too).
pub fn one_line(s: String) -> String {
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

/// Result with [`TrajectoryError`].
pub type Result<T> = std::result::Result<T, TrajectoryError>;

#[cfg(test)]
mod tests;
