//! IMU preintegration (Basalt-style, mid-point), residuals, analytic Jacobians, noise model.
//!
//! Conventions (ARCHITECTURE.md):
//! - [`NavState`] holds `T_w_i` (IMU in world), the world velocity and the two biases; its 15-dim
//!   tangent is `[δp, δφ, δv, δbg, δba]` with `p ← p + δp`, `R ← exp(δφ)·R` (left, world frame, as
//!   Basalt), `v ← v + δv`, biases additive.
//! - The preintegrated error state and the residual are ordered `[p, φ, v]` (Basalt); the rotation
//!   part of the delta is perturbed on the right, `ΔR̃ = ΔR·exp(δφ)` (Forster et al., TRO 2017).
//! - Gravity is a parameter; [`gravity_w`] gives the default `(0, 0, −9.81)` m/s².
//! - IMU model: `gyro = ω + bg + n_g`, `accel = Rᵀ(a − g) + ba + n_a`, white noises of continuous
//!   density σ (discrete variance σ²/Δt per step), biases random walks.

mod bias;
mod preint;
mod state;
#[cfg(test)]
mod test_traj;
mod transition;

pub use bias::BiasResidual;
pub use preint::{Delta, ImuResidual, Preintegration};
pub use state::NavState;
pub use transition::{Matrix15, Transition, transition};

use geometry::Scalar;
use nalgebra::Vector3;

/// Continuous-time IMU noise densities (as Kalibr and EuRoC `sensor.yaml` state them).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImuNoise {
    /// Gyroscope white noise, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Gyroscope bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
}

impl ImuNoise {
    /// Seed 000 Table II (the OpenVINS simulator's defaults).
    pub const SIM_DEFAULT: ImuNoise = ImuNoise {
        gyro_noise_density: 2.0e-4,
        gyro_random_walk: 2.0e-5,
        accel_noise_density: 5.0e-4,
        accel_random_walk: 4.0e-4,
    };
}

/// Default gravity in the world frame, `(0, 0, −9.81)` m/s² (world z up).
pub fn gravity_w<S: Scalar>() -> Vector3<S> {
    Vector3::new(S::zero(), S::zero(), S::c(-9.81))
}

/// Errors of IMU preintegration and weighting. Sample indices refer to the slice passed in.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImuError {
    /// The requested interval ends before it starts.
    #[error("IMU interval ends before it starts: [{t_start_ns}, {t_end_ns}] ns")]
    BackwardInterval {
        /// Start, ns.
        t_start_ns: i64,
        /// End, ns.
        t_end_ns: i64,
    },
    /// The samples do not bracket the interval (a sample at or before the start and one at or
    /// after the end are needed; nothing is extrapolated).
    #[error(
        "IMU samples [{first_ns:?}, {last_ns:?}] ns do not cover the interval [{t_start_ns}, {t_end_ns}] ns"
    )]
    NotCovered {
        /// Start of the interval, ns.
        t_start_ns: i64,
        /// End of the interval, ns.
        t_end_ns: i64,
        /// First sample time, ns (None if there are no samples).
        first_ns: Option<i64>,
        /// Last sample time, ns.
        last_ns: Option<i64>,
    },
    /// Sample time stamps are not strictly increasing.
    #[error("IMU sample {index} at {t_ns} ns is not after the previous one at {prev_ns} ns")]
    Unsorted {
        /// Index of the offending sample.
        index: usize,
        /// Its time, ns.
        t_ns: i64,
        /// Previous sample time, ns.
        prev_ns: i64,
    },
    /// A sample holds NaN or ±inf.
    #[error("IMU sample {index} at {t_ns} ns is not finite")]
    NonFinite {
        /// Index of the offending sample.
        index: usize,
        /// Its time, ns.
        t_ns: i64,
    },
    /// The preintegrated covariance is not positive definite (zero noise or an empty interval).
    #[error(
        "IMU preintegration covariance over [{t_start_ns}, {t_end_ns}] ns is not positive definite"
    )]
    NotPositiveDefinite {
        /// Start, ns.
        t_start_ns: i64,
        /// End, ns.
        t_end_ns: i64,
    },
    /// A noise parameter or time span that must be positive is not.
    #[error("IMU noise field `{field}` = {value} must be positive and finite")]
    InvalidNoise {
        /// Field name (e.g. `gyro_random_walk`, `dt`).
        field: &'static str,
        /// Offending value.
        value: f64,
    },
}
