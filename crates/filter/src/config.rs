//! Filter configuration (OpenVINS-like defaults, `rpng_sim` / EuRoC estimator configs).

use serde::{Deserialize, Serialize};

/// How the measurement update is computed (`--update`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum UpdateKind {
    /// Square-root filter, `F` by the permuted QR (seed 000 Lemma 2).
    Pqr,
    /// Square-root filter, `F` by the Cholesky factor of the normal matrix (sqrtVINS). The
    /// default: the benchmark measured it 6–13 % faster than P-QR per frame on all three shared
    /// streams in f32 (interleaved runs; the update stage's QR is slower than faer's product and
    /// Cholesky at these sizes), with the same accuracy (cond(F) stays near 1, so forming
    /// `I + AᵀA` loses nothing in f32).
    #[default]
    Llt,
    /// Covariance EKF, Joseph form (OpenVINS-style baseline).
    Ekf,
    /// Square-root information filter (baseline).
    Srif,
}

impl UpdateKind {
    /// Label used in reports (`srf-pqr`, `srf-llt`, `ekf`, `srif`).
    pub fn label(self) -> &'static str {
        match self {
            UpdateKind::Pqr => "srf-pqr",
            UpdateKind::Llt => "srf-llt",
            UpdateKind::Ekf => "ekf",
            UpdateKind::Srif => "srif",
        }
    }
}

/// Configuration of [`crate::Filter`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// Update algorithm.
    pub update: UpdateKind,
    /// Clones kept after marginalization (OpenVINS `max_clones`; one more exists during an update).
    pub max_clones: usize,
    /// Longest MSCKF tracks used per update (OpenVINS `max_msckf_in_update`).
    pub max_msckf_in_update: usize,
    /// SLAM features kept in the state (OpenVINS `max_slam`); 0 disables SLAM features.
    pub max_slam: usize,
    /// SLAM features initialized per frame (OpenVINS `max_slam_in_update`).
    pub max_slam_in_update: usize,
    /// Seconds after initialization before SLAM features are created (`dt_slam_delay`).
    pub dt_slam_delay_s: f64,
    /// Pixel noise σ, px.
    pub sigma_px: f64,
    /// χ² gate multiplier on the 95 % quantile (`chi2_multipler`).
    pub chi2_multiplier: f64,
    /// Fewest observations of an MSCKF feature over all cameras (OpenVINS: 2; a stereo pair
    /// at one clone will do).
    pub min_track_len: usize,
    /// Estimate the camera–IMU time offset.
    pub calib_time_offset: bool,
    /// Estimate the camera extrinsics `T_i_c`.
    pub calib_extrinsics: bool,
    /// Estimate the camera intrinsics and distortion.
    pub calib_intrinsics: bool,
    /// Prior σ of the time offset, s.
    pub prior_time_offset_s: f64,
    /// Prior σ of the extrinsic rotation, rad.
    pub prior_extr_rot_rad: f64,
    /// Prior σ of the extrinsic translation, m.
    pub prior_extr_trans_m: f64,
    /// Prior σ of fx, fy, cx, cy, px.
    pub prior_focal_center_px: f64,
    /// Prior σ of the distortion parameters.
    pub prior_distortion: f64,
    /// Initial σ of orientation, rad.
    pub init_sigma_ori_rad: f64,
    /// Initial σ of position, m.
    pub init_sigma_pos_m: f64,
    /// Initial σ of velocity, m/s.
    pub init_sigma_vel_mps: f64,
    /// Initial σ of the gyroscope bias, rad/s.
    pub init_sigma_bg: f64,
    /// Initial σ of the accelerometer bias, m/s².
    pub init_sigma_ba: f64,
    /// Gravity magnitude, m/s² (world z up).
    pub gravity: f64,
    /// Largest triangulation condition (ratio of the extreme eigenvalues of the ray system).
    pub max_triangulation_cond: f64,
    /// Nearest and farthest accepted feature depth, m.
    pub min_depth_m: f64,
    /// See [`FilterConfig::min_depth_m`].
    pub max_depth_m: f64,
    /// First-estimate Jacobians (OpenVINS `use_fej`): positions and velocities in `Φ` and the
    /// feature Jacobians at their first estimates.
    pub fej: bool,
    /// Record cond(F) per update in the diagnostics (an SVD-free diagonal estimate).
    pub record_cond: bool,
    /// Measurement compression of the MSCKF rows (a QR over the calibration and clone columns
    /// they touch) before the batched update, when its flop count says it pays
    /// (`compress` module); the update is the same in exact arithmetic.
    pub compress_msckf: bool,
    /// Take the covariance's smallest eigenvalue every this many frames for the report's
    /// health record (0: never; an O(n³) decomposition that allocates).
    pub health_eig_every: u64,
    /// Feature tracks reserved for at construction (their observation vectors, the track
    /// table and the per-frame selection lists), so that a frame allocates nothing until more
    /// tracks than this are alive at once; beyond it they grow as needed.
    pub reserve_tracks: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            update: UpdateKind::default(),
            max_clones: 11,
            max_msckf_in_update: 40,
            max_slam: 50,
            max_slam_in_update: 25,
            dt_slam_delay_s: 2.0,
            sigma_px: 1.0,
            chi2_multiplier: 1.0,
            min_track_len: 2,
            calib_time_offset: true,
            calib_extrinsics: true,
            calib_intrinsics: true,
            prior_time_offset_s: 0.01,
            prior_extr_rot_rad: 0.005,
            prior_extr_trans_m: 0.015,
            prior_focal_center_px: 1.0,
            prior_distortion: 0.005,
            init_sigma_ori_rad: 0.017,
            init_sigma_pos_m: 0.05,
            init_sigma_vel_mps: 0.01,
            init_sigma_bg: 0.02,
            init_sigma_ba: 0.02,
            gravity: 9.81,
            max_triangulation_cond: 1e4,
            min_depth_m: 0.1,
            max_depth_m: 60.0,
            fej: true,
            record_cond: true,
            compress_msckf: true,
            health_eig_every: crate::cov::HEALTH_EIG_EVERY,
            reserve_tracks: 1024,
        }
    }
}
