//! Trajectory evaluation: association, SE3/Sim3/pos-yaw alignment, ATE, RPE, NEES, plots.
//!
//! The definitions reproduce evo (association, Umeyama, `ape`/`rpe` statistics) and OpenVINS's
//! ov_eval (posyaw alignment, RPE over distance segments, NEES). [`evaluate`] is the one entry
//! point; its [`Report`] is what `rootvio eval --json` and the back ends' `--report` write.

pub mod align;
pub mod assoc;
pub mod metrics;
pub mod plot;
mod report;

pub use align::{AlignMode, Similarity, align};
pub use assoc::{Pairs, associate};
pub use metrics::Stats;
pub use report::{AteReport, NeesReport, Report, RpeDelta, RpeReport, RpeSegment};

use geometry::SE3;
use trajectory::Trajectory;

/// Evaluation failures: each says what is missing or degenerate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Not enough poses for the requested operation.
    #[error("{what} needs at least {need} associated poses, got {n}")]
    TooFewPoses {
        /// Poses available.
        n: usize,
        /// Poses needed.
        need: usize,
        /// The operation.
        what: &'static str,
    },
    /// No time stamps within the tolerance.
    #[error(
        "no matching time stamps between ground truth and estimate within {max_diff_s} s (time offset {offset_s} s)"
    )]
    NoOverlap {
        /// Tolerance, s.
        max_diff_s: f64,
        /// Offset added to the estimate, s.
        offset_s: f64,
    },
    /// Geometry that does not determine the alignment.
    #[error("degenerate alignment: {0}")]
    Degenerate(String),
    /// A trajectory file could not be read.
    #[error(transparent)]
    Trajectory(#[from] trajectory::TrajectoryError),
    /// A plot or report could not be written.
    #[error("{0}")]
    Output(String),
    /// A requested figure cannot be computed from these inputs (non-finite, or no usable data).
    #[error("{0}")]
    NotComputable(String),
}

/// What to compute.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// Alignment for ATE (and the ground-truth-to-estimate alignment of the position NEES).
    pub align: AlignMode,
    /// Align on the first N associated poses only (`Some(1)`: ov_eval's single-pose variant).
    pub align_first: Option<usize>,
    /// Association tolerance, ns (evo's default 10 ms).
    pub t_max_diff_ns: i64,
    /// Offset added to the estimate's time stamps, ns.
    pub t_offset_ns: i64,
    /// RPE frame deltas (evo `-d N -u f`); empty: none.
    pub rpe_deltas: Vec<usize>,
    /// RPE segment lengths, m; `None`: automatic (KITTI 100–800 m for paths over 1 km, else
    /// ov_eval's 8–40 m that fit the path).
    pub rpe_lengths: Option<Vec<f64>>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            align: AlignMode::PosYaw,
            align_first: None,
            t_max_diff_ns: 10_000_000,
            t_offset_ns: 0,
            rpe_deltas: vec![1],
            rpe_lengths: None,
        }
    }
}

/// ov_eval's tolerance on a segment's length, m.
pub const SEGMENT_LENGTH_TOL_M: f64 = 0.5;

/// Per-pair series for plots and further analysis (all in association order).
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Time of each pair (estimate stamp), s since the first pair.
    pub t_s: Vec<f64>,
    /// Ground-truth poses.
    pub gt: Vec<SE3<f64>>,
    /// Estimated poses after alignment.
    pub est_aligned: Vec<SE3<f64>>,
    /// Position error, m.
    pub pos_err_m: Vec<f64>,
    /// Orientation error, deg.
    pub ori_err_deg: Vec<f64>,
    /// Orientation / position NEES per pair (`None` without covariances; NaN where skipped).
    pub nees: Option<(Vec<f64>, Vec<f64>)>,
    /// The estimate-to-ground-truth alignment.
    pub alignment: Similarity<f64>,
}

/// Result of [`evaluate`].
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// The summary written as JSON.
    pub report: Report,
    /// Per-pair series.
    pub series: Series,
    /// Requested figures that were left out, one line each (e.g. an RPE delta beyond the
    /// sequence).
    pub warnings: Vec<String>,
}

fn auto_lengths(path_m: f64) -> Vec<f64> {
    if path_m >= 1000.0 {
        (1..=8).map(|k| 100.0 * k as f64).collect()
    } else {
        [8.0, 16.0, 24.0, 32.0, 40.0]
            .into_iter()
            .filter(|&l| l < path_m)
            .collect()
    }
}

/// Associates, aligns and computes ATE, RPE and (with covariances in `est`) NEES.
pub fn evaluate(
    gt: &Trajectory,
    est: &Trajectory,
    opt: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    let gt_t: Vec<i64> = gt.poses.iter().map(|p| p.t_ns).collect();
    let est_t: Vec<i64> = est.poses.iter().map(|p| p.t_ns).collect();
    let pairs = associate(&gt_t, &est_t, opt.t_max_diff_ns, opt.t_offset_ns)?;
    let n = enough(&pairs)?;
    let g = |k: usize| gt.poses[pairs.gt[k]].pose;
    let mut ea: Vec<SE3<f64>> = pairs.est.iter().map(|&k| est.poses[k].pose).collect();
    // NEES aligns the ground truth onto the estimate (its errors are reported after ATE's)
    let to_est = est
        .cov
        .as_ref()
        .map(|_| align::align_by(opt.align, n, g, |k| ea[k], opt.align_first));
    let (sim, ate, pos, ori) = ate(opt, n, g, &mut ea)?;
    let mut warnings = Vec::new();
    let rpe = rpe(opt, n, g, &ea, &mut warnings)?;
    let (nees, nees_series) = match (&est.cov, to_est) {
        (Some(cov), Some(to_est)) => {
            let mut acc = NeesAcc::new(to_est?, opt.align);
            for (k, &ie) in pairs.est.iter().enumerate() {
                acc.push(&g(k), &est.poses[ie].pose, &cov[ie]);
            }
            let (r, s) = acc.finish()?;
            (Some(r), Some(s))
        }
        _ => (None, None),
    };
    let t0 = est.poses[pairs.est[0]].t_ns;
    let t_s = pairs
        .est
        .iter()
        .map(|&k| (est.poses[k].t_ns - t0) as f64 * 1e-9)
        .collect();
    Ok(Evaluation {
        report: Report {
            ate: Some(ate),
            rpe: Some(rpe),
            nees,
        },
        series: Series {
            t_s,
            gt: (0..n).map(g).collect(),
            est_aligned: ea,
            pos_err_m: pos,
            ori_err_deg: ori,
            nees: nees_series,
            alignment: sim,
        },
        warnings,
    })
}

/// [`evaluate`]'s report (no series) of the estimate file `est` (OpenVINS or TUM columns),
/// read three times instead of held: stamps, then the associated poses, then (20 columns)
/// the covariances for NEES. It holds ~100 bytes per associated pose (the aligned estimate,
/// the pair's indices, one error series at a time) where [`evaluate`] holds ~500, so that
/// the end-of-run evaluation of a long run stays within the run's own memory. The figures
/// are [`evaluate`]'s bit for bit (same operations in the same order).
pub fn evaluate_file(
    gt: &Trajectory,
    est: &std::path::Path,
    opt: &EvalOptions,
) -> Result<(Report, Vec<String>), EvalError> {
    let mut est_t = Vec::new();
    let mut with_cov = false;
    trajectory::for_each_openvins(est, |p, c| {
        est_t.push(p.t_ns);
        with_cov = c.is_some();
        Ok(())
    })?;
    let pairs = {
        let gt_t: Vec<i64> = gt.poses.iter().map(|p| p.t_ns).collect();
        associate(&gt_t, &est_t, opt.t_max_diff_ns, opt.t_offset_ns)?
    };
    drop(est_t);
    let n = enough(&pairs)?;
    let g = |k: usize| gt.poses[pairs.gt[k]].pose;
    // the associated estimates, in pair order (a row may be paired more than once)
    let mut ea: Vec<SE3<f64>> = Vec::with_capacity(n);
    let mut row = 0;
    trajectory::for_each_openvins(est, |p, _| {
        while ea.len() < n && pairs.est[ea.len()] == row {
            ea.push(p.pose);
        }
        row += 1;
        Ok(())
    })?;
    if ea.len() != n {
        return Err(changed(est));
    }
    let to_est = with_cov.then(|| align::align_by(opt.align, n, g, |k| ea[k], opt.align_first));
    let (_, ate, pos, ori) = ate(opt, n, g, &mut ea)?;
    drop((pos, ori));
    let mut warnings = Vec::new();
    let rpe = rpe(opt, n, g, &ea, &mut warnings)?;
    drop(ea);
    let nees = match to_est {
        Some(to_est) => {
            let mut acc = NeesAcc::new(to_est?, opt.align);
            let (mut row, mut k, mut same) = (0, 0, true);
            trajectory::for_each_openvins(est, |p, c| {
                while k < n && pairs.est[k] == row {
                    match &c {
                        Some(c) => acc.push(&g(k), &p.pose, c),
                        None => same = false,
                    }
                    k += 1;
                }
                row += 1;
                Ok(())
            })?;
            if !(same && k == n) {
                return Err(changed(est));
            }
            Some(acc.finish()?.0)
        }
        None => None,
    };
    Ok((
        Report {
            ate: Some(ate),
            rpe: Some(rpe),
            nees,
        },
        warnings,
    ))
}

/// [`evaluate_file`]'s error for a file that changed between its reads.
fn changed(path: &std::path::Path) -> EvalError {
    EvalError::NotComputable(format!(
        "{}: the file changed while it was evaluated",
        path.display()
    ))
}

/// The number of pairs, at least 3.
fn enough(pairs: &Pairs) -> Result<usize, EvalError> {
    if pairs.len() < 3 {
        return Err(EvalError::TooFewPoses {
            n: pairs.len(),
            need: 3,
            what: "evaluation",
        });
    }
    Ok(pairs.len())
}

/// The alignment, the report and the position and orientation errors per pair of [`ate`].
type Ate = (Similarity<f64>, AteReport, Vec<f64>, Vec<f64>);

/// Aligns the `n` estimates `ea` onto the ground truth `g(k)` (in place) and computes the ATE.
fn ate(
    opt: &EvalOptions,
    n: usize,
    g: impl Fn(usize) -> SE3<f64> + Copy,
    ea: &mut [SE3<f64>],
) -> Result<Ate, EvalError> {
    let sim = align::align_by(opt.align, n, g, |k| ea[k], opt.align_first)?;
    for p in ea.iter_mut() {
        *p = sim.apply_pose(p);
    }
    let (pos, ori): (Vec<f64>, Vec<f64>) = ea
        .iter()
        .enumerate()
        .map(|(k, e)| ((g(k).t - e.t).norm(), metrics::angle_deg(e, &g(k))))
        .unzip();
    let (ps, os) = (Stats::of(&pos), Stats::of(&ori));
    if !(ps.rmse.is_finite() && os.rmse.is_finite() && sim.s.is_finite()) {
        return Err(EvalError::NotComputable(format!(
            "ATE is not finite (position RMSE {} m, orientation RMSE {} deg, scale {}): \
             the values of the estimate or ground truth are too large to compute with",
            ps.rmse, os.rmse, sim.s
        )));
    }
    let ate = AteReport {
        align: opt.align,
        align_first: opt.align_first,
        scale: sim.s,
        n,
        rmse_m: ps.rmse,
        rmse_deg: os.rmse,
        mean_m: ps.mean,
        median_m: ps.median,
        max_m: ps.max,
        min_m: ps.min,
        std_m: ps.std,
        mean_deg: os.mean,
        median_deg: os.median,
        max_deg: os.max,
        std_deg: os.std,
        final_m: pos[n - 1],
        final_deg: ori[n - 1],
    };
    Ok((sim, ate, pos, ori))
}

/// RPE over frame deltas and distance segments of the aligned estimates `ea` against `g(k)`;
/// deltas beyond the sequence go to `warnings`.
fn rpe(
    opt: &EvalOptions,
    n: usize,
    g: impl Fn(usize) -> SE3<f64> + Copy,
    ea: &[SE3<f64>],
    warnings: &mut Vec<String>,
) -> Result<RpeReport, EvalError> {
    let err = |i: usize, j: usize| metrics::relative_error_of(&g(i), &g(j), &ea[i], &ea[j]);
    let mut frames = Vec::new();
    for &d in &opt.rpe_deltas {
        let pr = metrics::frame_pairs(n, d);
        if pr.is_empty() {
            warnings.push(format!(
                "RPE frame delta {d} is beyond the sequence of {n} associated poses (largest \
                 usable delta {}); left out",
                n - 1
            ));
            continue;
        }
        let (t, r): (Vec<f64>, Vec<f64>) = pr.iter().map(|&(i, j)| err(i, j)).unzip();
        frames.push(RpeDelta {
            delta: d,
            trans_m: Stats::of(&t),
            rot_deg: Stats::of(&r),
        });
    }
    if !opt.rpe_deltas.is_empty() && frames.is_empty() {
        let ds: Vec<String> = opt.rpe_deltas.iter().map(|d| d.to_string()).collect();
        return Err(EvalError::NotComputable(format!(
            "RPE frame deltas {} are all beyond the sequence of {n} associated poses (largest \
             usable delta {})",
            ds.join(","),
            n - 1
        )));
    }
    if let Some(f) = frames
        .iter()
        .find(|f| !(f.trans_m.rmse.is_finite() && f.rot_deg.rmse.is_finite()))
    {
        return Err(EvalError::NotComputable(format!(
            "RPE over {} frames is not finite (translation RMSE {} m, rotation RMSE {} deg)",
            f.delta, f.trans_m.rmse, f.rot_deg.rmse
        )));
    }
    let dist = metrics::path_distances(n, g);
    let path_m = dist[n - 1];
    let lengths = opt
        .rpe_lengths
        .clone()
        .unwrap_or_else(|| auto_lengths(path_m));
    let segments = lengths
        .iter()
        .filter_map(|&l| {
            let (t, r): (Vec<f64>, Vec<f64>) = (0..n)
                .filter_map(|i| {
                    metrics::segment_end(&dist, i, l, SEGMENT_LENGTH_TOL_M).map(|j| err(i, j))
                })
                .unzip();
            (!t.is_empty()).then(|| {
                let (ts, rs) = (Stats::of(&t), Stats::of(&r));
                RpeSegment {
                    length_m: l,
                    trans_pct: 100.0 * ts.mean / l,
                    rot_deg_per_m: rs.mean / l,
                    trans_m: ts,
                    rot_deg: rs,
                }
            })
        })
        .collect::<Vec<_>>();
    if let Some(sg) = segments
        .iter()
        .find(|sg| !(sg.trans_m.rmse.is_finite() && sg.rot_deg.rmse.is_finite()))
    {
        return Err(EvalError::NotComputable(format!(
            "RPE over {} m segments is not finite (translation RMSE {} m, rotation RMSE {} deg)",
            sg.length_m, sg.trans_m.rmse, sg.rot_deg.rmse
        )));
    }
    Ok(RpeReport {
        path_length_m: path_m,
        frames,
        segments,
    })
}

type Cov = trajectory::PoseCov;

/// Per-pair orientation and position NEES (NaN where skipped).
type NeesSeries = (Vec<f64>, Vec<f64>);

/// NEES as ov_eval, one pair at a time: errors of the estimate against the ground truth
/// aligned onto the estimate with the same method (ov_eval aligns only the position this way
/// and takes the orientation error unaligned; with `none`, the reference summaries' setting,
/// both are the same). Pairs whose covariance is not positive definite are skipped and
/// counted.
struct NeesAcc {
    to_est: Similarity<f64>,
    mode: AlignMode,
    /// NEES of the pairs used, orientation and position.
    used: (Vec<f64>, Vec<f64>),
    /// Per pair, NaN where skipped.
    series: NeesSeries,
    skipped: usize,
}

impl NeesAcc {
    fn new(to_est: Similarity<f64>, mode: AlignMode) -> Self {
        Self {
            to_est,
            mode,
            used: Default::default(),
            series: Default::default(),
            skipped: 0,
        }
    }

    fn push(&mut self, g: &SE3<f64>, e: &SE3<f64>, (co, cp): &Cov) {
        let eo = metrics::ori_error(&self.to_est.apply_pose(g), e);
        let ep = self.to_est.apply_point(&g.t) - e.t;
        let (a, b) = match (
            metrics::mahalanobis_sq(&eo, co),
            metrics::mahalanobis_sq(&ep, cp),
        ) {
            (Some(a), Some(b)) => {
                self.used.0.push(a);
                self.used.1.push(b);
                (a, b)
            }
            _ => {
                self.skipped += 1;
                (f64::NAN, f64::NAN)
            }
        };
        self.series.0.push(a);
        self.series.1.push(b);
    }

    fn finish(self) -> Result<(NeesReport, NeesSeries), EvalError> {
        let (no, np) = &self.used;
        if no.is_empty() {
            return Err(EvalError::NotComputable(format!(
                "NEES cannot be computed: no covariance of the {} associated poses was \
                 positive definite (all {} skipped)",
                self.series.0.len(),
                self.skipped
            )));
        }
        let (a, b) = (Stats::of(no), Stats::of(np));
        if !(a.mean.is_finite() && b.mean.is_finite()) {
            return Err(EvalError::NotComputable(format!(
                "NEES is not finite (orientation {}, position {})",
                a.mean, b.mean
            )));
        }
        Ok((
            NeesReport {
                align: self.mode,
                ori: a.mean,
                pos: b.mean,
                ori_median: a.median,
                pos_median: b.median,
                n: no.len(),
                skipped: self.skipped,
            },
            self.series,
        ))
    }
}

#[cfg(test)]
mod tests;
