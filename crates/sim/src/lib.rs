//! Simulator: SE(3) B-spline trajectories, synthetic IMU and feature tracks, textured scenes
//! ray-cast through real camera models, written as EuRoC / KITTI folders or measurement streams.
//!
//! Entry point: [`simulate`] with a [`SimConfig`]; the pieces ([`paths`], [`scene`],
//! [`texture`], [`render`], [`imu_gen`], [`features`], [`rigs`]) are public for tests and tools.

pub mod features;
pub mod imu_gen;
mod lanes;
pub mod paths;
pub mod render;
pub mod rigs;
mod run;
pub mod scene;
pub mod terrain;
pub mod texture;

pub use run::{
    Builtin, InputFrame, NoisePreset, OutputFormat, Progress, SceneKind, SimConfig, SimReport,
    simulate,
};

use std::path::PathBuf;

/// Simulation failures, phrased for the user (file names included).
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be created or written.
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The input trajectory is unusable.
    #[error("{0}")]
    Input(String),
    /// A writer of another crate failed (its message names the file).
    #[error("{0}")]
    Output(String),
    /// Inconsistent options.
    #[error("{0}")]
    Invalid(String),
}

#[cfg(test)]
mod tests;
