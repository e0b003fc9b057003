//! Bounded records of a run's cost: [`MsSummary`] (per-frame times without keeping every
//! frame's) and [`ResourceSample`] (RSS and back-end time per frame, once per minute of
//! sequence time), so that memory stays flat however long the sequence is.

use crate::report::MsStats;
use serde::Serialize;

/// Per-frame times kept exactly up to this many; past it they go into the histogram.
pub const EXACT_CAP: usize = 4096;

/// Histogram range, ms: below [`HIST_LO_MS`] the first bin, above [`HIST_HI_MS`] the last.
pub const HIST_LO_MS: f64 = 1e-4;
/// Upper end of the histogram range, ms.
pub const HIST_HI_MS: f64 = 1e7;
/// Ratio of consecutive bin edges: quantiles past [`EXACT_CAP`] samples are within 0.5 %.
pub const HIST_RATIO: f64 = 1.01;

/// A streaming summary of per-frame times, ms: count, mean and max exact; median and p95 exact
/// up to [`EXACT_CAP`] samples, then from a log histogram with bins [`HIST_RATIO`] wide (about
/// 2 500 bins, 10 kB), so a run of hours keeps a fixed size.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MsSummary {
    exact: Vec<f64>,
    hist: Vec<u32>,
    n: u64,
    sum: f64,
    max: f64,
    min: f64,
}

fn n_bins() -> usize {
    ((HIST_HI_MS / HIST_LO_MS).ln() / HIST_RATIO.ln()).ceil() as usize + 1
}

fn bin(v: f64) -> usize {
    if v.is_nan() || v <= HIST_LO_MS {
        return 0;
    }
    (((v / HIST_LO_MS).ln() / HIST_RATIO.ln()) as usize).min(n_bins() - 1)
}

impl MsSummary {
    /// An empty summary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Books one time, ms.
    pub fn push(&mut self, v: f64) {
        if self.n == 0 || v < self.min {
            self.min = v;
        }
        if self.n == 0 || v > self.max {
            self.max = v;
        }
        self.n += 1;
        self.sum += v;
        if self.hist.is_empty() {
            self.exact.push(v);
            if self.exact.len() > EXACT_CAP {
                self.hist = vec![0; n_bins()];
                for x in std::mem::take(&mut self.exact) {
                    self.hist[bin(x)] += 1;
                }
            }
        } else {
            let b = bin(v);
            self.hist[b] = self.hist[b].saturating_add(1);
        }
    }

    /// Times booked.
    pub fn len(&self) -> usize {
        self.n as usize
    }

    /// No time booked.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Mean, median, p95 (nearest rank) and max, as [`MsStats::of`] gives them for the same
    /// times up to [`EXACT_CAP`] samples; past it median and p95 are the geometric centres of
    /// their histogram bins, clamped to the range seen.
    pub fn stats(&self) -> MsStats {
        if self.hist.is_empty() {
            return MsStats::of(&self.exact);
        }
        let n = self.n;
        let quantile = |q: f64| {
            let rank = ((q * n as f64).ceil() as u64).clamp(1, n);
            let mut acc = 0u64;
            for (i, &c) in self.hist.iter().enumerate() {
                acc += u64::from(c);
                if acc >= rank {
                    let centre = HIST_LO_MS * HIST_RATIO.powf(i as f64 + 0.5);
                    return centre.clamp(self.min, self.max);
                }
            }
            self.max
        };
        MsStats {
            mean: self.sum / n as f64,
            median: quantile(0.5),
            p95: quantile(0.95),
            max: self.max,
        }
    }
}

impl FromIterator<f64> for MsSummary {
    fn from_iter<T: IntoIterator<Item = f64>>(it: T) -> Self {
        let mut s = Self::new();
        it.into_iter().for_each(|v| s.push(v));
        s
    }
}

/// Resident set size of this process now, MiB (`VmRSS` of `/proc/self/status`; `None` where
/// there is none, i.e. off Linux).
pub fn rss_mb() -> Option<f64> {
    status_kb("VmRSS:").map(|k| k as f64 / 1024.0)
}

/// Peak resident set size of this process so far, MiB (`VmHWM`).
pub fn peak_rss_mb() -> Option<f64> {
    status_kb("VmHWM:").map(|k| k as f64 / 1024.0)
}

/// CPU time (user + system) of the calling thread, ms (`/proc/thread-self/stat`, in clock
/// ticks of 10 ms; `None` off Linux).
pub fn thread_cpu_ms() -> Option<f64> {
    if !cfg!(target_os = "linux") {
        return None;
    }
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // the fields after the command name (which may hold spaces, in parentheses): state is
    // field 3, utime 14, stime 15
    let rest = &s[s.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 * 10.0)
}

fn status_kb(key: &str) -> Option<u64> {
    if !cfg!(target_os = "linux") {
        return None;
    }
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// One sample of the run's cost, taken when the frames' time crosses a whole minute after the
/// first frame (and once at the end of the run).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ResourceSample {
    /// Sequence time since the first frame, s.
    pub t_s: f64,
    /// Frames the back end processed since the previous sample.
    pub frames: u64,
    /// Mean wall time of those frames' [`crate::Backend::add_frame`], ms.
    pub backend_ms_per_frame: f64,
    /// CPU time of the back-end thread (the one feeding the back end) since the previous
    /// sample per frame, ms: unlike the wall time, not inflated by other processes on a loaded
    /// machine (Linux, `/proc/thread-self/stat`, 10 ms ticks; worker threads a back end starts
    /// are not included; absent elsewhere).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backend_cpu_ms_per_frame: Option<f64>,
    /// Resident set size, MiB (absent off Linux).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rss_mb: Option<f64>,
}

/// Samples kept at most (a day of sequence time); later ones replace the newest.
pub const RESOURCE_CAP: usize = 1440;

/// Sampling period of [`ResourceSample`]s in sequence time, ns: one minute.
pub const RESOURCE_PERIOD_NS: i64 = 60_000_000_000;

/// Takes a [`ResourceSample`] per minute of sequence time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ResourceSampler {
    t0: Option<i64>,
    next_ns: i64,
    frames: u64,
    ms: f64,
    last_t: i64,
    cpu0: Option<f64>,
    /// The samples so far.
    pub samples: Vec<ResourceSample>,
}

impl ResourceSampler {
    /// Books a processed frame at `t_ns` that took `ms`; samples when a minute boundary is
    /// crossed.
    pub fn frame(&mut self, t_ns: i64, ms: f64) {
        if self.t0.is_none() {
            self.cpu0 = thread_cpu_ms();
        }
        let t0 = *self.t0.get_or_insert(t_ns);
        if self.next_ns == 0 {
            self.next_ns = RESOURCE_PERIOD_NS;
        }
        self.frames += 1;
        self.ms += ms;
        self.last_t = t_ns.max(self.last_t);
        let dt = t_ns.saturating_sub(t0);
        if dt >= self.next_ns {
            self.sample(dt);
            // a gap in the data skips the minutes without frames
            while self.next_ns <= dt {
                self.next_ns = self.next_ns.saturating_add(RESOURCE_PERIOD_NS);
            }
        }
    }

    fn sample(&mut self, dt: i64) {
        let cpu = thread_cpu_ms();
        let per_frame = |v: f64| v / self.frames.max(1) as f64;
        let s = ResourceSample {
            backend_cpu_ms_per_frame: match (cpu, self.cpu0) {
                (Some(b), Some(a)) => Some(per_frame(b - a)),
                _ => None,
            },
            t_s: dt as f64 / 1e9,
            frames: self.frames,
            backend_ms_per_frame: if self.frames > 0 {
                self.ms / self.frames as f64
            } else {
                0.0
            },
            rss_mb: rss_mb(),
        };
        if self.samples.len() >= RESOURCE_CAP {
            self.samples.pop();
        }
        self.samples.push(s);
        self.frames = 0;
        self.ms = 0.0;
        self.cpu0 = cpu;
    }

    /// The final sample at the end of the run (the frames since the last sample).
    pub fn finish(&mut self) {
        if let Some(t0) = self.t0
            && (self.frames > 0 || self.samples.is_empty())
        {
            self.sample(self.last_t.saturating_sub(t0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_is_exact_when_short_and_close_when_long() {
        let v = [4.0, 1.0, 3.0, 2.0];
        let s: MsSummary = v.iter().copied().collect();
        assert_eq!(s.stats(), MsStats::of(&v));
        assert_eq!(s.len(), 4);
        // 100 000 times from 0.5 to 50 ms: a fixed size, quantiles within the bin width
        let v: Vec<f64> = (0..100_000)
            .map(|i| 0.5 * 100f64.powf(i as f64 / 1e5))
            .collect();
        let s: MsSummary = v.iter().copied().collect();
        assert!(s.exact.is_empty() && s.hist.len() == n_bins() && n_bins() < 3000);
        let (a, b) = (s.stats(), MsStats::of(&v));
        assert_eq!((a.max, s.len()), (b.max, 100_000));
        assert!((a.mean - b.mean).abs() < 1e-9 * b.mean);
        for (x, y) in [(a.median, b.median), (a.p95, b.p95)] {
            assert!((x / y - 1.0).abs() < 0.006, "{x} vs {y}");
        }
        assert_eq!(MsSummary::new().stats(), MsStats::default());
    }

    #[test]
    fn one_resource_sample_per_minute_of_sequence_time() {
        let mut r = ResourceSampler::default();
        // 10 Hz for 150 s, 2 ms per frame, then a 5-minute gap and 10 more seconds
        let mut t = 1_000_000_000_000i64;
        for _ in 0..1500 {
            r.frame(t, 2.0);
            t += 100_000_000;
        }
        t += 300_000_000_000;
        for _ in 0..100 {
            r.frame(t, 4.0);
            t += 100_000_000;
        }
        r.finish();
        let s = &r.samples;
        assert_eq!(s.len(), 4, "{s:?}");
        assert_eq!((s[0].t_s, s[0].frames), (60.0, 601));
        assert_eq!((s[1].t_s, s[1].frames), (120.0, 600));
        assert_eq!(s[0].backend_ms_per_frame, 2.0);
        // the frame after the gap samples once, the rest go into the final sample
        assert_eq!((s[2].frames, s[3].frames), (300, 99));
        assert_eq!(s[3].backend_ms_per_frame, 4.0);
        assert_eq!(s[0].rss_mb.is_some(), cfg!(target_os = "linux"));
        assert_eq!(
            s[0].backend_cpu_ms_per_frame.is_some(),
            cfg!(target_os = "linux")
        );
        // the thread's CPU time grows with work done
        if let Some(a) = thread_cpu_ms() {
            let mut x = 0u64;
            for i in 0..30_000_000u64 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
            }
            assert!(thread_cpu_ms().unwrap() >= a, "{x}");
        }
    }
}
