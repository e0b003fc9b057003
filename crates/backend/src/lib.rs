//! The one back-end interface (DESIGN.md "seams"): both estimators, the smoother (seed 001) and
//! the filter (seed 000), implement [`Backend`]; the pipeline, the CLI, the evaluation and the
//! tests only see this trait, [`Estimate`] and [`Diagnostics`].
//!
//! Contract: measurements arrive in time order. Before [`Backend::add_frame`] is called for a
//! frame at `t`, every IMU sample up to and including the first one at or after `t` has been
//! given to [`Backend::add_imu`] (VIO needs the interval covered; the pipeline holds the frame
//! back until then, as OpenVINS's and Basalt's drivers do).

use geometry::Scalar;
use imu::NavState;
use measurement::{FeatureFrame, ImuSample};
use std::collections::BTreeMap;

mod diagnostics;
pub mod dyninit;
mod init;
pub mod pipeline;
pub mod report;
pub mod resources;
pub mod stereo_offset;
pub use diagnostics::{
    Diagnostics, EVENTS_CAP, GaugeDeltas, GaugeEntry, MinTrack, StageClock, StageTimes,
};
pub use dyninit::{DynamicInitConfig, InitRig};
pub use init::{
    GroundTruth, InitMode, Initialized, Initializer, StaticInitConfig, rotation_between,
    static_init,
};
pub use pipeline::{
    DEFAULT_MAX_IMU_GAP_NS, FrontStage, PipelineError, PipelineMode, PipelineOptions,
    PipelineOutput, Progress, run_pipeline, run_pipeline_with_front,
};
pub use report::{Estimates, RunInfo, RunReport, estimates_trajectory};
pub use resources::{MsSummary, ResourceSample};

/// The estimate a back end gives for one camera frame (the online, not smoothed, state).
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate<S: Scalar> {
    /// Frame time, ns (IMU clock).
    pub t_ns: i64,
    /// Navigation state of the IMU at `t_ns` (`T_w_i`, velocity, biases).
    pub state: NavState<S>,
    /// Marginal covariance of the pose, rows/cols `[δp, δφ]` in the [`NavState::boxplus`]
    /// tangent (world-frame rotation error), when the back end has one (boxed: an estimate without one stays small, which matters for hours of them).
    pub pose_cov: Option<Box<[[f64; 6]; 6]>>,
}

/// Errors a back end reports. A back end that returns an error for a frame can still be fed
/// the next frames; [`BackendError::Fatal`] means it cannot go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// The input breaks the contract (e.g. time going backwards); the item is skipped.
    #[error("back end: {0}")]
    BadInput(String),
    /// The estimator cannot go on.
    #[error("back end failed: {0}")]
    Fatal(String),
}

/// A visual(-inertial) odometry back end over precision `S`.
pub trait Backend<S: Scalar>: Send {
    /// Short name for reports (`smoother`, `filter`).
    fn name(&self) -> &'static str;
    /// Variant label for reports (e.g. `ns/sqrt`, `srf-pqr`).
    fn variant(&self) -> String;
    /// Feeds one IMU sample (ignored by VO back ends).
    fn add_imu(&mut self, sample: &ImuSample) -> Result<(), BackendError>;
    /// Processes one (multi-)camera frame of feature observations and returns the estimate at
    /// its time, or `None` while the back end is not initialized.
    fn add_frame(&mut self, frame: &FeatureFrame) -> Result<Option<Estimate<S>>, BackendError>;
    /// Drops the estimate (window or filter state, tracks, IMU samples) and starts over: the
    /// next frames initialize again through the back end's [`Initializer`], from the IMU
    /// samples fed after this call; counters and events are kept (`why` is added to the
    /// events). The pipeline calls it after an IMU gap ([`PipelineOptions::max_imu_gap_ns`]):
    /// integrating across seconds without IMU gives a meaningless prediction.
    fn reset(&mut self, why: &str);
    /// Diagnostics collected so far (stage times, counters, gauge, series).
    fn diagnostics(&self) -> &Diagnostics;
    /// The landmarks currently in the estimator's state, in the world frame (m), for
    /// visualization (`rootvio run --mcap-out`); called after a frame, only when asked for.
    /// None by default.
    fn landmarks(&self) -> Vec<nalgebra::Vector3<f64>> {
        Vec::new()
    }
    /// The camera–IMU clock offset (ns, `t_imu = t_cam + offset`) the back end uses now, when
    /// it estimates one online: the pipeline hands a frame at camera time `t` over once the
    /// IMU reached `t + offset`, so that the back end can propagate to the frame's IMU-clock
    /// time. `None` (the default): the fixed [`PipelineOptions::time_offset_ns`].
    ///
    /// A fixed offset is wrong once the estimate moved past it: the filter would clone at the
    /// last IMU sample instead of at `t + offset`, see the offset error as one to grow, and
    /// grow it without bound (seen on a stream simulated with 8 ms: started at 0 it reached
    /// 24 ms).
    fn time_offset_ns(&self) -> Option<i64> {
        None
    }
}

/// Scalar values of a configuration, for `--print-config` and reports.
pub type ConfigMap = BTreeMap<String, serde_json::Value>;
