//! The `rootvio run` configuration file (TOML): one `[run]` section with the choices of the
//! command line and one section per back end. Unknown keys are errors naming the file and
//! line; `--print-config` writes the effective configuration in the same format.

use crate::CliError;
use eval::AlignMode;
use geometry::Precision;
use serde::{Deserialize, Serialize};
use smoother::SmootherConfig;
use std::path::Path;

/// Back end (`--backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// Square-root sliding-window smoother (seed 001).
    Smoother,
    /// Square-root covariance filter (seed 000).
    Filter,
}

/// Initialization source (`--init`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum InitKind {
    /// Streams: `gt` when the dataset has ground truth, else `data`. Image datasets: `data`,
    /// falling back to the ground truth when neither static nor dynamic initialization
    /// succeeds within `init.wait_s` + `init.dynamic.window_s`.
    Auto,
    /// The first state from the dataset's ground truth.
    Gt,
    /// From the data (the IMU at rest, else the moving platform over a window of frames; VO:
    /// the identity).
    Data,
}

/// Stereo VO on a rectified pinhole pair: whether the second camera's disparity offset is
/// estimated from the data first (`--stereo-offset`, [`backend::stereo_offset`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StereoOffsetMode {
    /// Estimate it over the first `stereo_offset_frames` frames and correct the second
    /// camera's principal point when the offset is significant (over 0.2 px and 4 standard
    /// errors); nothing on other rigs or with an IMU.
    Auto,
    /// Use the calibration as given.
    Off,
}

/// The `[run]` section: what the command line chooses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    /// Back end.
    pub backend: BackendKind,
    /// Precision of the whole pipeline.
    pub precision: Precision,
    /// Visual odometry only (no IMU).
    pub vo: bool,
    /// Initialization source.
    pub init: InitKind,
    /// Alignment for the ATE of the report.
    pub align: AlignMode,
    /// Measurements read ahead on the reader thread (bounded channel capacity).
    pub queue: usize,
    /// Stereo VO: estimate the disparity offset of a rectified pair first.
    pub stereo_offset: StereoOffsetMode,
    /// Frames of that first pass.
    pub stereo_offset_frames: usize,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            backend: BackendKind::Smoother,
            precision: Precision::F64,
            vo: false,
            init: InitKind::Auto,
            align: AlignMode::Se3,
            queue: 256,
            stereo_offset: StereoOffsetMode::Auto,
            stereo_offset_frames: 100,
        }
    }
}

/// Everything `rootvio run` is configured with.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Command-line choices.
    pub run: RunSection,
    /// The smoother's parameters.
    pub smoother: SmootherConfig,
    /// The filter's parameters.
    pub filter: filter::FilterConfig,
    /// The front end's parameters (image datasets).
    pub frontend: frontend::FrontEndConfig,
    /// Initialization from the data: static (the IMU at rest), `[init.dynamic]` (moving).
    pub init: backend::StaticInitConfig,
}

/// 1-based line of byte `offset` in `text`.
pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

impl RunConfig {
    /// Parses TOML; errors are one line `FILE:LINE: message` (`name` stands for the file).
    pub fn from_toml(text: &str, name: &str) -> Result<Self, CliError> {
        toml::from_str(text).map_err(|e| {
            let msg = e.message().trim().replace('\n', "; ");
            match e.span() {
                Some(s) => CliError::Msg(format!("{name}:{}: {msg}", line_of(text, s.start))),
                None => CliError::Msg(format!("{name}: {msg}")),
            }
        })
    }

    /// Reads a TOML file.
    pub fn load(path: &Path) -> Result<Self, CliError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CliError::Msg(format!("{}: {e}", path.display())))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// The configuration as TOML that [`RunConfig::from_toml`] reads back.
    pub fn to_toml(&self) -> String {
        // plain structs of numbers, strings and enums: cannot fail
        toml::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use smoother::{MargKind, OptKind};

    #[test]
    fn round_trip_and_errors_name_file_and_line() {
        let mut c = RunConfig::default();
        assert_eq!(RunConfig::from_toml(&c.to_toml(), "x").unwrap(), c);
        c.run.precision = Precision::F32;
        c.run.vo = true;
        c.run.init = InitKind::Gt;
        c.run.align = AlignMode::PosYaw;
        c.smoother.opt = OptKind::Sc;
        c.smoother.marg = MargKind::ScLdlt;
        c.smoother.lm_lambda_min = 1.234e-7;
        c.smoother.init_pose_weight = 1e8;
        c.smoother.threads = 2;
        let text = c.to_toml();
        assert!(
            text.contains("[smoother]") && text.contains("[run]"),
            "{text}"
        );
        assert!(text.contains("marg = \"sc-ldlt\""), "{text}");
        assert_eq!(RunConfig::from_toml(&text, "x").unwrap(), c);

        // partial files take the defaults for the rest
        let p = RunConfig::from_toml("[smoother]\nmax_kfs = 9\n", "x").unwrap();
        assert_eq!(p.smoother.max_kfs, 9);
        assert_eq!(p.run, RunSection::default());

        let e = RunConfig::from_toml("[smoother]\nmax_kfs = 9\nmax_kf = 3\n", "cfg.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("cfg.toml:3: unknown field `max_kf`"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        let e = RunConfig::from_toml("[run]\n\nprecision = \"f16\"\n", "cfg.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("cfg.toml:3: ") && e.contains("f16"), "{e}");
        let e = RunConfig::from_toml("[filterx]\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:1: unknown field `filterx`"), "{e}");
        let e = RunConfig::from_toml("[run\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:1: "), "{e}");
    }
}
