//! Square-root sliding-window smoother (seed 001, Basalt's √VIO/√VO): landmarks eliminated by
//! nullspace projection or Schur complement behind one seam (`sqrt::linearization`), LM on the
//! reduced camera system with an LDLT solve, flat-QR marginalization into a square-root prior
//! with first-estimate Jacobians, keyframes as Basalt, outlier rejection, gauge diagnostics.

mod config;

pub use config::{MargKind, OptKind, SmootherConfig};

use backend::{Backend, BackendError, Diagnostics, Estimate, GroundTruth};
use measurement::{FeatureFrame, ImuSample};
use sqrt::SqrtScalar;

/// Errors building a smoother.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmootherSetupError {
    /// The rig cannot be used (no camera, no IMU for VIO, …).
    #[error("smoother: {0}")]
    Rig(String),
}

/// The smoother back end.
pub struct Smoother<S: SqrtScalar> {
    cfg: SmootherConfig,
    diag: Diagnostics,
    _s: std::marker::PhantomData<S>,
}

impl<S: SqrtScalar> Smoother<S> {
    /// A smoother for `rig`; `vo` selects stereo VO (no IMU, 6-DoF gauge); `gt` initializes
    /// from ground truth at the first frame (`--init gt`), otherwise from the IMU at rest.
    pub fn new(
        cfg: SmootherConfig,
        rig: &calib::Rig,
        vo: bool,
        gt: Option<GroundTruth>,
    ) -> Result<Self, SmootherSetupError> {
        let _ = (rig, vo, gt);
        Ok(Self {
            cfg,
            diag: Diagnostics::default(),
            _s: std::marker::PhantomData,
        })
    }
}

impl<S: SqrtScalar> Backend<S> for Smoother<S> {
    fn name(&self) -> &'static str {
        "smoother"
    }
    fn variant(&self) -> String {
        format!("{:?}/{:?}", self.cfg.opt, self.cfg.marg).to_lowercase()
    }
    fn add_imu(&mut self, _sample: &ImuSample) -> Result<(), BackendError> {
        Ok(())
    }
    fn add_frame(&mut self, _frame: &FeatureFrame) -> Result<Option<Estimate<S>>, BackendError> {
        Err(BackendError::Fatal("smoother under construction".into()))
    }
    fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }
}
