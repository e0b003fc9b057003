//! The diagnostics record both back ends fill: stage times, fault and outlier counters,
//! gauge-freedom entries (smoother) and named time series (filter condition numbers,
//! calibration estimates, smallest eigenvalues).

use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Accumulated wall time of one named stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Total time, ms.
    pub total_ms: f64,
    /// How many times the stage ran.
    pub count: u64,
}

/// Cost change of the marginalization prior along each gauge direction (seed 001 §5.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GaugeDeltas {
    /// Global translation along world x (1 m).
    pub x: f64,
    /// … y.
    pub y: f64,
    /// … z.
    pub z: f64,
    /// Global rotation about world x (1 rad, first order).
    pub roll: f64,
    /// … y.
    pub pitch: f64,
    /// … z (the VIO gauge direction).
    pub yaw: f64,
    /// A random unit direction (a non-gauge reference).
    pub random: f64,
}

/// One gauge diagnostic, taken at a marginalization.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GaugeEntry {
    /// Time of the newest frame, ns.
    pub t_ns: i64,
    /// Prior cost change per direction, evaluated in f64.
    #[serde(rename = "dE")]
    pub de: GaugeDeltas,
    /// Smallest eigenvalue of the prior's `H_m = J_mᵀJ_m` (f64).
    pub min_eig: f64,
}

/// Everything a back end reports besides its estimates.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Diagnostics {
    /// Wall time per stage (e.g. `linearize`, `nullspace_qr`, `rcs`, `solve`, …).
    pub stages: BTreeMap<String, StageTimes>,
    /// Event counters (outliers removed, χ² rejections, resets, …).
    pub counters: BTreeMap<String, u64>,
    /// Gauge diagnostics, one per marginalization (smoother).
    pub gauge: Vec<GaugeEntry>,
    /// Named time series `(t_ns, value)` (condition numbers, calibration, eigenvalues).
    pub series: BTreeMap<String, Vec<(i64, f64)>>,
    /// Human-readable events (initialization, resets), in order.
    pub events: Vec<String>,
}

impl Diagnostics {
    /// Adds `ms` to stage `name`.
    pub fn add_stage(&mut self, name: &str, ms: f64) {
        // look up before inserting: the per-frame path allocates a key only the first time
        let s = match self.stages.get_mut(name) {
            Some(s) => s,
            None => self.stages.entry(name.to_string()).or_default(),
        };
        s.total_ms += ms;
        s.count += 1;
    }
    /// Adds `n` to counter `name`.
    pub fn count(&mut self, name: &str, n: u64) {
        match self.counters.get_mut(name) {
            Some(c) => *c += n,
            None => {
                self.counters.insert(name.to_string(), n);
            }
        }
    }
    /// Appends `(t_ns, v)` to series `name`.
    pub fn push_series(&mut self, name: &str, t_ns: i64, v: f64) {
        self.series
            .entry(name.to_string())
            .or_default()
            .push((t_ns, v));
    }
}

/// A stopwatch that books elapsed time into stages: `let mut c = StageClock::start();`
/// … `c.lap(&mut diag, "solve")` books the time since the previous lap.
#[derive(Clone, Copy, Debug)]
pub struct StageClock {
    last: Instant,
}

impl StageClock {
    /// Starts the clock now.
    pub fn start() -> Self {
        Self {
            last: Instant::now(),
        }
    }
    /// Books the time since the last lap (or start) into `stage` and restarts.
    pub fn lap(&mut self, diag: &mut Diagnostics, stage: &str) {
        let now = Instant::now();
        diag.add_stage(stage, (now - self.last).as_secs_f64() * 1e3);
        self.last = now;
    }
    /// Restarts without booking.
    pub fn reset(&mut self) {
        self.last = Instant::now();
    }
}
