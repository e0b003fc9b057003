//! The run report both back ends write (`rootvio run --report`): what ran, timing, the
//! evaluation against ground truth (`eval`'s ATE / RPE / NEES sections) and the back end's
//! [`Diagnostics`] (outliers, gauge, counters, series, events), the reader's fault counts and
//! the effective configuration.

use crate::pipeline::PipelineOutput;
use crate::resources::ResourceSample;
use crate::{Diagnostics, Estimate, GaugeEntry, MinTrack};
use eval::{AlignMode, AteReport, EvalOptions, NeesReport, RpeReport};
use geometry::Scalar;
use nalgebra::Matrix3;
use serde::Serialize;
use std::collections::BTreeMap;
use trajectory::{PoseCov, StampedCov6, StampedPose, Trajectory};

/// Summary of per-frame times, ms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MsStats {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl MsStats {
    /// Statistics of `v` (all zero when empty).
    pub fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        };
        let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
        Self {
            mean: s.iter().sum::<f64>() / n as f64,
            median,
            p95: s[rank - 1],
            max: s[n - 1],
        }
    }
}

/// One stage of the back end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StageReport {
    /// Total wall time, ms.
    pub total_ms: f64,
    /// Times the stage ran.
    pub count: u64,
    /// `total_ms` divided by the frames processed.
    pub ms_per_frame: f64,
}

/// The `timing` section.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Timing {
    /// Wall time of each `add_frame` call.
    pub backend_ms_per_frame: MsStats,
    /// Wall time of the front end per image frame (image datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frontend_ms_per_frame: Option<MsStats>,
    /// Per stage, from [`Diagnostics::stages`].
    pub stages: BTreeMap<String, StageReport>,
    /// Wall time of the whole run (reading included), s.
    pub wall_s: f64,
    /// Duration of the data (first to last measurement), s.
    pub data_s: f64,
}

/// The `resources` section: the run's memory and time per frame over the sequence.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Resources {
    /// One sample per minute of sequence time after the first frame, and one at the end.
    pub per_minute: Vec<ResourceSample>,
    /// Peak resident set size of the process when the report was built, MiB (`VmHWM`, and at
    /// least every sample's RSS; absent off Linux).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_rss_mb: Option<f64>,
    /// Largest RSS of the later samples over the RSS after the first minute (absent for runs
    /// shorter than two samples or off Linux): 1.1 means 10 % growth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rss_growth_after_first_minute: Option<f64>,
}

impl Resources {
    /// From the pipeline's samples, with the peak RSS now.
    pub fn of(per_minute: &[ResourceSample]) -> Self {
        let first = per_minute
            .first()
            .filter(|s| s.t_s >= crate::resources::RESOURCE_PERIOD_NS as f64 / 1e9)
            .and_then(|s| s.rss_mb);
        let later = per_minute
            .iter()
            .skip(1)
            .filter_map(|s| s.rss_mb)
            .reduce(f64::max);
        Self {
            per_minute: per_minute.to_vec(),
            // VmHWM follows the kernel's lazily synced counters and can read a little below an
            // earlier VmRSS sample: the peak is at least every sample
            peak_rss_mb: crate::resources::peak_rss_mb()
                .map(|p| per_minute.iter().filter_map(|s| s.rss_mb).fold(p, f64::max)),
            rss_growth_after_first_minute: match (first, later) {
                (Some(a), Some(b)) if a > 0.0 => Some(b / a),
                _ => None,
            },
        }
    }
}

/// What ran, for [`RunReport::build`].
#[derive(Clone, Debug, PartialEq)]
pub struct RunInfo {
    /// Dataset path (as given).
    pub dataset: Option<String>,
    /// Back-end name ([`crate::Backend::name`]).
    pub backend: String,
    /// Back-end variant ([`crate::Backend::variant`]).
    pub variant: String,
    /// `f32` or `f64`.
    pub precision: String,
    /// Visual odometry (no IMU).
    pub vo: bool,
    /// Alignment for the ATE.
    pub align: AlignMode,
    /// Alignment for the NEES: `none` when the back end started from ground truth (its frame
    /// is the ground truth's, and an alignment would move the tightly known first poses; OpenVINS
    /// reports its NEES unaligned too), else the ATE's.
    pub nees_align: AlignMode,
    /// Reader fault counts (item kind → count).
    pub faults: BTreeMap<String, u64>,
    /// The effective configuration.
    pub config: serde_json::Value,
    /// Front-end counts (image datasets), as the caller summarizes them.
    pub front_end: Option<serde_json::Value>,
    /// Why the run ended before the end of the data (Ctrl-C, a fatal error), if it did.
    pub stopped: Option<String>,
}

/// The run report (serialized as JSON by [`RunReport::to_json`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunReport {
    /// Dataset path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset: Option<String>,
    /// The run ended before the end of the data (the figures cover what was processed).
    pub partial: bool,
    /// Why it ended early.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
    /// Frames handed to the back end.
    pub frames: usize,
    /// Estimates returned (frames after initialization).
    pub estimates: usize,
    /// IMU samples fed.
    pub imu_samples: u64,
    /// Items the back end rejected as bad input (skipped).
    pub rejected: u64,
    /// Back end name.
    pub backend: String,
    /// Back end variant.
    pub variant: String,
    /// Precision.
    pub precision: String,
    /// Visual odometry.
    pub vo: bool,
    /// Timing.
    pub timing: Timing,
    /// Data duration / wall time of the run (above 1: faster than real time).
    pub real_time_factor: f64,
    /// Absolute trajectory error against the dataset's ground truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate: Option<AteReport>,
    /// Relative pose error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rpe: Option<RpeReport>,
    /// NEES (when every estimate has a pose covariance).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nees: Option<NeesReport>,
    /// Front-end counts (image datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub front_end: Option<serde_json::Value>,
    /// Why there is no evaluation (no ground truth, too few poses, …).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_error: Option<String>,
    /// Diagnostics counters whose name starts with `outlier`.
    pub outliers: BTreeMap<String, u64>,
    /// Gauge diagnostics, one per marginalization.
    pub gauge: Vec<GaugeEntry>,
    /// All diagnostics counters.
    pub counters: BTreeMap<String, u64>,
    /// Named time series `(t_ns, value)`.
    pub series: BTreeMap<String, Vec<(i64, f64)>>,
    /// Numerical health over the run: smallest value of each quantity that must stay
    /// positive ([`Diagnostics::health`]).
    pub health: BTreeMap<String, MinTrack>,
    /// Memory and time per frame over the sequence.
    pub resources: Resources,
    /// Events in order.
    pub events: Vec<String>,
    /// Reader fault counts.
    pub faults: BTreeMap<String, u64>,
    /// The effective configuration.
    pub config: serde_json::Value,
}

/// The estimated trajectory (`T_w_i`, f64) of `estimates`, with covariances converted to
/// [`PoseCov`] when every estimate has one.
pub fn estimates_trajectory<S: Scalar>(estimates: &[Estimate<S>]) -> Trajectory {
    let poses = estimates
        .iter()
        .map(|e| StampedPose {
            t_ns: e.t_ns,
            pose: e.state.t_w_i.cast(),
        })
        .collect::<Vec<_>>();
    let cov =
        (!estimates.is_empty() && estimates.iter().all(|e| e.pose_cov.is_some())).then(|| {
            poses
                .iter()
                .zip(estimates)
                .map(|(p, e)| pose_cov(&p.pose.r.matrix(), e.pose_cov.as_ref().expect("checked")))
                .collect()
        });
    Trajectory { poses, cov }
}

/// Converts an [`Estimate::pose_cov`] (`[δp, δφ]`, world-frame rotation error
/// `R_true = Exp(δφ) R`) to `eval`'s (orientation, position) with the body-frame orientation
/// error `R_true = R Exp(θ)`: `θ = Rᵀ δφ`, so `Σ_θ = Rᵀ Σ_φ R`.
pub fn pose_cov(r: &Matrix3<f64>, c: &[[f64; 6]; 6]) -> PoseCov {
    let block = |o: usize| Matrix3::from_fn(|i, j| c[o + i][o + j]);
    let th = r.transpose() * block(3) * r;
    let p = block(0);
    let arr = |m: Matrix3<f64>| std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
    (arr(th), arr(p))
}

/// An [`Estimate::pose_cov`] as OpenVINS's 6×6 `[θ, p]` covariance (body-frame orientation
/// error `θ = Rᵀδφ`, cross terms kept): `Σ' = T Σ Tᵀ` with `T = [[0, Rᵀ], [I, 0]]`.
pub fn pose_cov6(r: &Matrix3<f64>, c: &[[f64; 6]; 6]) -> [[f64; 6]; 6] {
    let mut t = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    t.fixed_view_mut::<3, 3>(0, 3).copy_from(&r.transpose());
    t.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&Matrix3::identity());
    let s = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|i, j| c[i][j]);
    let o = t * s * t.transpose();
    std::array::from_fn(|i| std::array::from_fn(|j| 0.5 * (o[(i, j)] + o[(j, i)])))
}

/// The estimates' pose covariances in OpenVINS's `[θ, p]` form, when every estimate has one.
pub fn estimates_cov6<S: Scalar>(estimates: &[Estimate<S>]) -> Option<Vec<StampedCov6>> {
    (!estimates.is_empty() && estimates.iter().all(|e| e.pose_cov.is_some())).then(|| {
        estimates
            .iter()
            .map(|e| StampedCov6 {
                t_ns: e.t_ns,
                cov: pose_cov6(
                    &e.state.t_w_i.cast::<f64>().r.matrix(),
                    e.pose_cov.as_ref().expect("checked"),
                ),
            })
            .collect()
    })
}

/// Where [`RunReport::build`] takes the estimates it evaluates from.
#[derive(Clone, Copy, Debug)]
pub enum Estimates<'a> {
    /// [`PipelineOutput::estimates`] (kept in memory: tests and short runs).
    Kept,
    /// The trajectory file as written (OpenVINS or TUM columns), read back as
    /// [`eval::evaluate_file`] does, without holding it: the report's figures are those of
    /// `rootvio eval` on the output.
    File(&'a std::path::Path),
    /// The written file could not be kept for the evaluation: why.
    Unreadable(&'a str),
}

impl RunReport {
    /// Builds the report; `gt` is the dataset's ground truth (`None`: no evaluation) and `est`
    /// says where the estimates come from.
    pub fn build<S: Scalar>(
        info: RunInfo,
        out: &PipelineOutput<S>,
        diag: &Diagnostics,
        gt: Option<&Trajectory>,
        est: Estimates<'_>,
    ) -> Self {
        let frames = out.frames;
        let per_frame = |ms: f64| if frames > 0 { ms / frames as f64 } else { 0.0 };
        let stages = diag
            .stages
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    StageReport {
                        total_ms: s.total_ms,
                        count: s.count,
                        ms_per_frame: per_frame(s.total_ms),
                    },
                )
            })
            .collect();
        let timing = Timing {
            backend_ms_per_frame: out.frame_ms.stats(),
            frontend_ms_per_frame: (!out.front_ms.is_empty()).then(|| out.front_ms.stats()),
            stages,
            wall_s: out.wall_s,
            data_s: out.data_s(),
        };
        let real_time_factor = if out.wall_s > 0.0 {
            out.data_s() / out.wall_s
        } else {
            0.0
        };
        let (mut ate, mut rpe, mut nees, mut eval_error) = (None, None, None, None);
        match gt {
            None => eval_error = Some("the dataset has no ground truth".into()),
            Some(gt) => {
                let kept =
                    matches!(est, Estimates::Kept).then(|| estimates_trajectory(&out.estimates));
                let read_back = |e: &dyn std::fmt::Display| {
                    format!("the estimates could not be read back: {e}")
                };
                let evaluate = |align| {
                    let opt = EvalOptions {
                        align,
                        ..EvalOptions::default()
                    };
                    let r = match (est, &kept) {
                        (Estimates::File(p), _) => eval::evaluate_file(gt, p, &opt).map(|r| r.0),
                        (Estimates::Unreadable(why), _) => return Err(read_back(&why)),
                        (Estimates::Kept, t) => {
                            let empty = Trajectory::default();
                            eval::evaluate(gt, t.as_ref().unwrap_or(&empty), &opt)
                                .map(|ev| ev.report)
                        }
                    };
                    r.map_err(|e| match e {
                        eval::EvalError::Trajectory(e) => read_back(&e),
                        e => e.to_string(),
                    })
                };
                let first = evaluate(info.align);
                match first {
                    Ok(r) => {
                        ate = r.ate;
                        rpe = r.rpe;
                        nees = r.nees;
                    }
                    Err(e) => eval_error = Some(e),
                }
                if nees.is_some() && info.nees_align != info.align {
                    match evaluate(info.nees_align) {
                        Ok(r) => nees = r.nees,
                        Err(e) => eval_error = Some(format!("NEES: {e}")),
                    }
                }
            }
        }
        let outliers = diag
            .counters
            .iter()
            .filter(|(k, _)| k.starts_with("outlier"))
            .map(|(k, v)| (k.clone(), *v))
            .collect();
        Self {
            dataset: info.dataset,
            partial: info.stopped.is_some(),
            stopped: info.stopped,
            frames,
            estimates: out.estimates_n,
            imu_samples: out.imu_samples,
            rejected: out.bad_input,
            backend: info.backend,
            variant: info.variant,
            precision: info.precision,
            vo: info.vo,
            timing,
            real_time_factor,
            ate,
            rpe,
            nees,
            front_end: info.front_end,
            eval_error,
            outliers,
            gauge: diag.gauge.clone(),
            counters: diag.counters.clone(),
            series: diag.series.clone(),
            health: diag.health.clone(),
            resources: Resources::of(&out.resources),
            events: diag.events.clone(),
            faults: info.faults,
            config: info.config,
        }
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // plain structs of numbers, strings and JSON values: cannot fail
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// A few lines for the terminal: frames, ATE, ms/frame, real-time factor.
    pub fn summary(&self) -> String {
        let t = &self.timing.backend_ms_per_frame;
        let mut s = format!(
            "{} {} ({}, {}{}): {} frames, {} estimates\n",
            self.backend,
            self.variant,
            self.precision,
            if self.vo { "VO" } else { "VIO" },
            if self.rejected > 0 {
                format!(", {} items rejected", self.rejected)
            } else {
                String::new()
            },
            self.frames,
            self.estimates
        );
        if let Some(w) = &self.stopped {
            s += &format!("PARTIAL: stopped early ({w}); the figures cover the frames processed\n");
        }
        match (&self.ate, &self.eval_error) {
            (Some(a), _) => {
                s += &format!(
                    "ATE (align {}, {} poses): {:.4} m, {:.3} deg\n",
                    a.align, a.n, a.rmse_m, a.rmse_deg
                )
            }
            (None, Some(e)) => s += &format!("ATE: not computed: {e}\n"),
            (None, None) => {}
        }
        if let Some(n) = &self.nees {
            s += &format!("NEES: orientation {:.3}, position {:.3}\n", n.ori, n.pos);
        }
        // how it initialized (or why it did not)
        let init = |e: &&String| {
            e.starts_with("initialized")
                || e.starts_with("static initialization")
                || e.starts_with("dynamic initialization")
                || e.starts_with("VO: first frame")
        };
        match self.events.iter().find(init) {
            Some(e) => s += &format!("init: {e}\n"),
            None => {
                if let Some(w) = self
                    .events
                    .iter()
                    .find(|e| e.starts_with("waiting to initialize"))
                {
                    s += &format!("not initialized: {w}\n");
                }
            }
        }
        if let Some(f) = &self.timing.frontend_ms_per_frame {
            s += &format!(
                "front end: {:.3} ms/frame mean, {:.3} median, {:.3} p95\n",
                f.mean, f.median, f.p95
            );
        }
        let fps = if self.timing.wall_s > 0.0 {
            self.frames as f64 / self.timing.wall_s
        } else {
            0.0
        };
        s += &format!(
            "back end: {:.3} ms/frame mean, {:.3} median, {:.3} p95; wall {:.2} s, {fps:.1} frames/s, real-time factor {:.2}\n",
            t.mean, t.median, t.p95, self.timing.wall_s, self.real_time_factor
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GaugeDeltas;
    use geometry::{SE3, SO3};
    use imu::NavState;
    use nalgebra::Vector3;

    fn pose(k: usize) -> SE3<f64> {
        let a = k as f64 * 0.1;
        SE3::new(
            SO3::exp(&Vector3::new(0.0, 0.0, a)),
            Vector3::new(a.cos(), a.sin(), 0.05 * a),
        )
    }

    #[test]
    fn stats_and_covariance_conversion() {
        let s = MsStats::of(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.mean, s.median, s.p95, s.max), (2.5, 2.5, 4.0, 4.0));
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(MsStats::of(&v).p95, 95.0);
        assert_eq!(MsStats::of(&[]), MsStats::default());
        // world-frame δφ about z with R = rotation about x by 90°: body-frame θ about −y
        let r = SO3::exp(&Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0)).matrix();
        let mut c = [[0.0; 6]; 6];
        c[5][5] = 4.0;
        c[0][0] = 1.0;
        let (o, p) = pose_cov(&r, &c);
        assert!(
            (o[1][1] - 4.0).abs() < 1e-12 && o[2][2].abs() < 1e-12,
            "{o:?}"
        );
        assert_eq!(p[0][0], 1.0);
    }

    #[test]
    fn report_has_the_keys() {
        let estimates: Vec<Estimate<f32>> = (0..30)
            .map(|k| {
                let mut state = NavState::identity(k as i64 * 50_000_000);
                state.t_w_i = pose(k).cast();
                let mut c = [[0.0; 6]; 6];
                (0..6).for_each(|i| c[i][i] = 1e-4);
                Estimate {
                    t_ns: state.t_ns,
                    state,
                    pose_cov: Some(Box::new(c)),
                }
            })
            .collect();
        let gt = Trajectory::from_poses(
            (0..30)
                .map(|k| StampedPose {
                    t_ns: k as i64 * 50_000_000,
                    pose: pose(k),
                })
                .collect(),
        );
        let out = PipelineOutput {
            estimates_n: estimates.len(),
            frame_ms: std::iter::repeat_n(1.0, 30).collect(),
            front_ms: Default::default(),
            resources: vec![
                ResourceSample {
                    t_s: 60.0,
                    frames: 20,
                    backend_ms_per_frame: 1.0,
                    backend_cpu_ms_per_frame: Some(0.9),
                    rss_mb: Some(100.0),
                },
                ResourceSample {
                    t_s: 90.0,
                    frames: 10,
                    backend_ms_per_frame: 1.0,
                    backend_cpu_ms_per_frame: None,
                    rss_mb: Some(105.0),
                },
            ],
            frames: 30,
            imu_samples: 300,
            bad_input: 0,
            bad_input_first: Vec::new(),
            imu_gaps: 0,
            imu_gap_frames: 0,
            imu_gap_first: Vec::new(),
            imu_dropouts: 0,
            no_feature_frames: 0,
            wall_s: 0.5,
            span_ns: Some((0, 1_450_000_000)),
            interrupted: false,
            estimates,
        };
        let mut diag = Diagnostics::default();
        diag.add_stage("solve", 3.0);
        diag.count("outliers_removed", 4);
        diag.count("keyframes", 5);
        diag.gauge.push(GaugeEntry {
            t_ns: 7,
            de: GaugeDeltas::default(),
            min_eig: 1e-9,
        });
        diag.push_series("cond", 1, 2.0);
        diag.track_min("srf_min_abs_diag_u", 1, 0.25);
        diag.events.push("initialized".into());
        let info = RunInfo {
            dataset: Some("d".into()),
            backend: "smoother".into(),
            variant: "ns/sqrt".into(),
            precision: "f32".into(),
            vo: false,
            align: AlignMode::Se3,
            nees_align: AlignMode::None,
            faults: [("duplicate IMU time stamps".to_string(), 2)].into(),
            config: serde_json::json!({"smoother": {"max_kfs": 7}}),
            front_end: None,
            stopped: None,
        };
        let r = RunReport::build(info.clone(), &out, &diag, Some(&gt), Estimates::Kept);
        let v: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
        assert_eq!(v["frames"], 30);
        assert_eq!(v["backend"], "smoother");
        assert_eq!(v["variant"], "ns/sqrt");
        assert_eq!(v["precision"], "f32");
        for k in ["mean", "median", "p95", "max"] {
            assert_eq!(v["timing"]["backend_ms_per_frame"][k], 1.0, "{k}");
        }
        assert_eq!(v["timing"]["stages"]["solve"]["total_ms"], 3.0);
        assert_eq!(v["timing"]["stages"]["solve"]["ms_per_frame"], 0.1);
        assert_eq!(v["timing"]["wall_s"], 0.5);
        assert!((v["real_time_factor"].as_f64().unwrap() - 2.9).abs() < 1e-12);
        assert_eq!(v["ate"]["align"], "se3");
        assert!(v["ate"]["rmse_m"].as_f64().unwrap() < 1e-6);
        assert!(v["ate"]["rmse_deg"].as_f64().unwrap() < 1e-3);
        assert!(v["nees"]["pos"].is_number());
        // the NEES is taken with its own alignment (none: the run started from ground truth)
        assert_eq!(v["nees"]["align"], "none");
        assert_eq!(v["outliers"], serde_json::json!({"outliers_removed": 4}));
        assert_eq!(v["counters"]["keyframes"], 5);
        let g = &v["gauge"][0];
        assert_eq!(g["t_ns"], 7);
        for k in ["x", "y", "z", "roll", "pitch", "yaw", "random"] {
            assert!(g["dE"][k].is_number(), "{k}");
        }
        assert_eq!(g["min_eig"], 1e-9);
        assert_eq!(v["series"]["cond"][0], serde_json::json!([1, 2.0]));
        assert_eq!(v["events"][0], "initialized");
        assert_eq!(v["health"]["srf_min_abs_diag_u"]["min"], 0.25);
        assert_eq!(v["health"]["srf_min_abs_diag_u"]["not_positive"], 0);
        let res = &v["resources"];
        assert_eq!(res["per_minute"][1]["rss_mb"], 105.0);
        assert_eq!(res["per_minute"][0]["backend_ms_per_frame"], 1.0);
        assert!((res["rss_growth_after_first_minute"].as_f64().unwrap() - 1.05).abs() < 1e-12);
        assert_eq!(res["peak_rss_mb"].is_number(), cfg!(target_os = "linux"));
        assert_eq!(v["faults"]["duplicate IMU time stamps"], 2);
        assert_eq!(v["config"]["smoother"]["max_kfs"], 7);
        assert!(v.get("eval_error").is_none());
        assert!(r.summary().contains("30 frames"), "{}", r.summary());

        // no ground truth: no ATE, the reason instead
        let r = RunReport::build(info, &out, &diag, None, Estimates::Kept);
        let v: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
        assert!(v.get("ate").is_none());
        assert!(v["eval_error"].as_str().unwrap().contains("ground truth"));
    }
}
