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
    /// Gauge diagnostics, one per marginalization (smoother), thinned like the series
    /// ([`Diagnostics::push_gauge`]).
    pub gauge: Vec<GaugeEntry>,
    /// Named time series `(t_ns, value)` (condition numbers, calibration, eigenvalues), each
    /// thinned to at most [`SERIES_CAP`] + 1 evenly spaced samples
    /// ([`Diagnostics::push_series`]).
    pub series: BTreeMap<String, Vec<(i64, f64)>>,
    /// Human-readable events (initialization, resets), in order: the first [`EVENTS_CAP`]
    /// ([`Diagnostics::push_event`]; the rest are counted in `counters["events_dropped"]`).
    pub events: Vec<String>,
    /// Numerical health: the smallest value over the run of named quantities that must stay
    /// positive (smallest diagonal of the filter's `U` or `P`, smallest eigenvalue of `P` or of
    /// the smoother's prior), with how often they were not ([`Diagnostics::track_min`]).
    pub health: BTreeMap<String, MinTrack>,
    /// Thinning state of `gauge` and of each series (not reported).
    #[serde(skip)]
    thinning: BTreeMap<String, Thinning>,
}

/// Events kept in [`Diagnostics::events`]; later ones are counted only.
pub const EVENTS_CAP: usize = 200;

/// The smallest value of a quantity that must stay positive, over a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MinTrack {
    /// Smallest finite value seen (`null` in JSON when there was none).
    pub min: f64,
    /// Time of that value, ns.
    pub t_min_ns: i64,
    /// The newest value.
    pub last: f64,
    /// Values seen.
    pub samples: u64,
    /// Values at or below zero (the form lost positive definiteness).
    pub not_positive: u64,
    /// Values that were NaN or infinite.
    pub non_finite: u64,
}

impl Default for MinTrack {
    fn default() -> Self {
        Self {
            min: f64::INFINITY,
            t_min_ns: 0,
            last: f64::NAN,
            samples: 0,
            not_positive: 0,
            non_finite: 0,
        }
    }
}

impl MinTrack {
    /// Books one value.
    pub fn push(&mut self, t_ns: i64, v: f64) {
        self.samples += 1;
        self.last = v;
        if !v.is_finite() {
            self.non_finite += 1;
            return;
        }
        if v <= 0.0 {
            self.not_positive += 1;
        }
        if v < self.min {
            self.min = v;
            self.t_min_ns = t_ns;
        }
    }
}

/// Most samples a series (or the gauge record) keeps on the stride, so memory and the report
/// stay bounded over hours of data: past it, every other sample is dropped and the stride
/// doubles. 1024 to 2047 evenly spaced samples plus the newest remain, enough for any plot.
pub const SERIES_CAP: usize = 1024;

/// Which samples of a thinned record are kept: those whose index is a multiple of `stride`,
/// plus the newest.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Thinning {
    pushed: u64,
    stride: u64,
}

impl Default for Thinning {
    fn default() -> Self {
        Self {
            pushed: 0,
            stride: 1,
        }
    }
}

/// Appends `item` to `v`, keeping the samples at multiples of the stride and the newest one
/// (the previous newest goes if it is off the stride); when more than `cap` are on the stride,
/// every other one goes and the stride doubles. The first sample is always kept.
fn push_thinned<T>(v: &mut Vec<T>, th: &mut Thinning, cap: usize, item: T) {
    if v.capacity() == 0 {
        // the whole record at once: the per-frame path does not reallocate it later
        v.reserve_exact(2 * cap + 2);
    }
    let i = th.pushed;
    if i > 0 && !(i - 1).is_multiple_of(th.stride) {
        v.pop(); // the previous newest, off the stride
    }
    v.push(item);
    th.pushed += 1;
    if i.is_multiple_of(th.stride) && v.len() > cap {
        // all of v is on the stride now: positions 0, 1, 2, … are indices 0, s, 2s, …
        let newest = v.pop();
        let mut k = 0usize;
        v.retain(|_| {
            k += 1;
            k % 2 == 1
        });
        th.stride *= 2;
        v.extend(newest);
    }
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
    /// Appends `(t_ns, v)` to series `name`, thinned to at most [`SERIES_CAP`] + 1 samples.
    pub fn push_series(&mut self, name: &str, t_ns: i64, v: f64) {
        let (series, th) = match (self.series.get_mut(name), self.thinning.get_mut(name)) {
            (Some(s), Some(t)) => (s, t),
            _ => (
                self.series.entry(name.to_string()).or_default(),
                self.thinning.entry(name.to_string()).or_default(),
            ),
        };
        push_thinned(series, th, SERIES_CAP, (t_ns, v));
    }
    /// Appends an event, keeping the first [`EVENTS_CAP`] (a run that fails every update stays
    /// bounded); later ones are counted in `counters["events_dropped"]`.
    pub fn push_event(&mut self, e: String) {
        if self.events.len() < EVENTS_CAP {
            self.events.push(e);
        } else {
            self.count("events_dropped", 1);
        }
    }
    /// Books `v` at `t_ns` into the health record `name` ([`MinTrack`]).
    pub fn track_min(&mut self, name: &str, t_ns: i64, v: f64) {
        match self.health.get_mut(name) {
            Some(m) => m.push(t_ns, v),
            None => {
                let mut m = MinTrack::default();
                m.push(t_ns, v);
                self.health.insert(name.to_string(), m);
            }
        }
    }
    /// Appends a gauge entry, thinned like a series.
    pub fn push_gauge(&mut self, g: GaugeEntry) {
        let th = self.thinning.entry(String::new()).or_default();
        push_thinned(&mut self.gauge, th, SERIES_CAP, g);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinned_series_are_bounded_even_and_end_with_the_newest() {
        for n in [1usize, 2, 5, 1024, 1025, 1026, 2048, 2049, 3000, 100_000] {
            let mut d = Diagnostics::default();
            for i in 0..n {
                d.push_series("s", i as i64, i as f64);
            }
            let v = &d.series["s"];
            assert!(
                v.len() <= SERIES_CAP + 1 && v.len() <= n,
                "{n}: {}",
                v.len()
            );
            assert_eq!(v[0].0, 0);
            assert_eq!(v.last().unwrap().0, n as i64 - 1, "{n}: the newest is kept");
            // all but the newest evenly spaced by one power-of-two stride
            let body = &v[..v.len() - 1];
            if body.len() >= 2 {
                let s = body[1].0 - body[0].0;
                assert!(s > 0 && (s as u64).is_power_of_two(), "{n}: stride {s}");
                assert!(body.windows(2).all(|w| w[1].0 - w[0].0 == s), "{n}");
                // thinning starts only past the cap
                assert_eq!(s == 1, n <= SERIES_CAP, "{n}: stride {s}");
                let newest = v.last().unwrap().0;
                assert!(newest - body.last().unwrap().0 <= s, "{n}");
            }
            if n > 2 * SERIES_CAP {
                assert!(v.len() > SERIES_CAP / 2, "{n}: kept {}", v.len());
            }
        }
        // series thin independently of each other and of the gauge record
        let mut d = Diagnostics::default();
        for i in 0..5000 {
            d.push_series("a", i, 0.0);
            if i % 10 == 0 {
                d.push_series("b", i, 0.0);
            }
            d.push_gauge(GaugeEntry {
                t_ns: i,
                ..Default::default()
            });
        }
        assert_eq!(d.series["b"].len(), 500);
        assert!(d.series["a"].len() <= SERIES_CAP + 1);
        assert!(d.gauge.len() <= SERIES_CAP + 1 && d.gauge.last().unwrap().t_ns == 4999);
    }

    #[test]
    fn events_are_capped_and_health_tracks_the_minimum() {
        let mut d = Diagnostics::default();
        for i in 0..EVENTS_CAP + 5 {
            d.push_event(format!("e{i}"));
        }
        assert_eq!(d.events.len(), EVENTS_CAP);
        assert_eq!(d.events[0], "e0");
        assert_eq!(d.counters["events_dropped"], 5);
        for (t, v) in [(1, 3.0), (2, 0.5), (3, f64::NAN), (4, -1e-9), (5, 2.0)] {
            d.track_min("u", t, v);
        }
        let m = d.health["u"];
        assert_eq!((m.min, m.t_min_ns, m.last), (-1e-9, 4, 2.0));
        assert_eq!((m.samples, m.not_positive, m.non_finite), (5, 1, 1));
        let j = serde_json::to_value(MinTrack::default()).unwrap();
        assert!(j["min"].is_null() && j["samples"] == 0, "{j}");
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
