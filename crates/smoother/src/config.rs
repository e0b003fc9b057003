//! Smoother configuration. Defaults are Basalt's EuRoC defaults (`../shared/anchors/basalt.md`
//! §6) unless stated; unknown keys in a config file are errors (Basalt silently ignores them).

use serde::{Deserialize, Serialize};

/// How landmarks are eliminated in the optimization (`--opt`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptKind {
    /// Nullspace projection by in-place QR per landmark (seed 001 §4.1).
    Ns,
    /// Per-landmark Schur complement (baseline).
    Sc,
}

/// How old states are marginalized (`--marg`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MargKind {
    /// Flat QR into a square-root prior (seed 001 §4.2–4.3).
    Sqrt,
    /// Schur complement on the Hessian, Hessian prior (baseline).
    Sc,
    /// Schur complement, then a pivoted LDLT square root (Basalt's `SqToSqrt`).
    ScLdlt,
}

/// All smoother parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmootherConfig {
    /// Landmark elimination in the optimization.
    pub opt: OptKind,
    /// Marginalization variant.
    pub marg: MargKind,
    /// Full states (pose, velocity, biases) kept in the window.
    pub max_states: usize,
    /// Keyframe poses kept in the window.
    pub max_kfs: usize,
    /// A keyframe needs more than this many frames since the last one.
    pub min_frames_after_kf: usize,
    /// A keyframe is taken when tracked/(tracked + new) of cam0 falls below this.
    pub new_kf_keypoints_thresh: f64,
    /// A keyframe whose hosted landmarks are tracked below this ratio is dropped first.
    pub kf_marg_feature_ratio: f64,
    /// Pixel noise σ, px.
    pub obs_std_dev: f64,
    /// Huber threshold on the pixel residual norm, px.
    pub obs_huber_thresh: f64,
    /// Minimum baseline for triangulation, m.
    pub min_triangulation_dist: f64,
    /// LM iterations (accepted and rejected steps) per frame.
    pub max_iterations: usize,
    /// λ at the start of every frame's optimization.
    pub lm_lambda_initial: f64,
    /// Smallest λ and the absolute floor of the RCS-diagonal damping.
    pub lm_lambda_min: f64,
    /// Optimization stops once λ exceeds this.
    pub lm_lambda_max: f64,
    /// Stop when the relative cost decrease is below this.
    pub lm_rel_cost_tol: f64,
    /// Stop when max |δ| is below this.
    pub lm_inc_tol: f64,
    /// Weight (1/σ²) of the initial position and yaw prior (VIO) or pose prior (VO).
    pub init_pose_weight: f64,
    /// Weight of the initial accelerometer-bias prior.
    pub init_ba_weight: f64,
    /// Weight of the initial gyroscope-bias prior.
    pub init_bg_weight: f64,
    /// Marginalize landmarks not seen in the newest frame.
    pub marg_lost_landmarks: bool,
    /// After optimization, observations whose pixel residual exceeds this are removed, px
    /// (Basalt: 3, dead in its code; measured here: 3 px removes genuine 3σ inliers and costs
    /// 25 % ATE on udel_gore_stereo, 6 px removes only gross outliers).
    pub outlier_threshold: f64,
    /// A landmark is kept only with at least this many observations.
    pub min_landmark_obs: usize,
    /// Largest accepted inverse distance at triangulation, 1/m.
    pub max_inv_dist: f64,
    /// Worker threads for landmark linearization and RCS accumulation (1 = sequential).
    pub threads: usize,
    /// Compute the gauge-freedom diagnostics (seed 001 §5.2) of the marginalization prior.
    pub gauge_diagnostics: bool,
    /// The gauge diagnostics run at every `gauge_every`-th marginalization, the first included
    /// (0 and 1: every one). They take an SVD of the prior, 0.34 ms of a 6 ms frame on the
    /// rendered EuRoC-like sequences when run at every one; every 5th keeps the series for
    /// plots and the extremes for the report at a fifth of the cost.
    pub gauge_every: usize,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        Self {
            opt: OptKind::Ns,
            marg: MargKind::Sqrt,
            max_states: 3,
            max_kfs: 7,
            min_frames_after_kf: 5,
            new_kf_keypoints_thresh: 0.7,
            kf_marg_feature_ratio: 0.1,
            obs_std_dev: 0.5,
            obs_huber_thresh: 1.0,
            min_triangulation_dist: 0.05,
            max_iterations: 7,
            lm_lambda_initial: 1e-4,
            lm_lambda_min: 1e-6,
            lm_lambda_max: 1e2,
            lm_rel_cost_tol: 1e-6,
            lm_inc_tol: 1e-4,
            init_pose_weight: 1e8,
            init_ba_weight: 10.0,
            init_bg_weight: 100.0,
            marg_lost_landmarks: true,
            outlier_threshold: 6.0,
            min_landmark_obs: 2,
            max_inv_dist: 3.0,
            threads: 1,
            gauge_diagnostics: true,
            gauge_every: 5,
        }
    }
}
