//! Error statistics and the metrics: ATE (as evo `ape -r trans_part / angle_deg` and ov_eval),
//! RPE over frame deltas (evo `rpe -d N -u f`), RPE over distance segments (ov_eval), NEES
//! (ov_eval: not divided by the DoF, ideal 3).

use geometry::SE3;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Summary statistics of a set of non-negative errors, as evo's `stats.json` (std is the
/// population standard deviation, median the mean of the two middle values for even n).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Number of values.
    pub n: usize,
    /// sqrt(mean(e²)).
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
    /// Sum of squares.
    pub sse: f64,
}

impl Stats {
    /// Statistics of `v` (all zero for an empty slice).
    pub fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        let n = v.len() as f64;
        let sse: f64 = v.iter().map(|e| e * e).sum();
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let m = s.len() / 2;
        let median = if s.len() % 2 == 1 {
            s[m]
        } else {
            0.5 * (s[m - 1] + s[m])
        };
        Self {
            n: v.len(),
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: s[0],
            max: s[s.len() - 1],
            sse,
        }
    }
}

/// Rotation angle |Log(R_aᵀ R_b)| in degrees.
pub fn angle_deg(a: &SE3<f64>, b: &SE3<f64>) -> f64 {
    (a.r.inverse() * b.r).log().norm().to_degrees()
}

/// Absolute errors per pair: position |p_gt − p_est| (m) and orientation
/// |Log(R_estᵀ R_gt)| (deg), with the estimate already aligned.
pub fn ate_errors(gt: &[SE3<f64>], est: &[SE3<f64>]) -> (Vec<f64>, Vec<f64>) {
    gt.iter()
        .zip(est)
        .map(|(g, e)| ((g.t - e.t).norm(), angle_deg(e, g)))
        .unzip()
}

/// Relative pose error of the pair (i, j): E = (Q_iᵀ Q_j)⁻¹ (P_iᵀ P_j) with Q ground truth and
/// P estimate (evo `rpe_base`, ov_eval `T_error_in_c2`); returns (|t_E| m, |Log R_E| deg).
pub fn relative_error(gt: &[SE3<f64>], est: &[SE3<f64>], i: usize, j: usize) -> (f64, f64) {
    relative_error_of(&gt[i], &gt[j], &est[i], &est[j])
}

/// [`relative_error`] of the ground-truth poses `(q_i, q_j)` and estimates `(p_i, p_j)`.
pub fn relative_error_of(
    q_i: &SE3<f64>,
    q_j: &SE3<f64>,
    p_i: &SE3<f64>,
    p_j: &SE3<f64>,
) -> (f64, f64) {
    let q = q_i.inverse() * *q_j;
    let p = p_i.inverse() * *p_j;
    let e = q.inverse() * p;
    (e.t.norm(), e.r.log().norm().to_degrees())
}

/// Consecutive pairs every `delta` frames, (0, d), (d, 2d), … (evo `filter_pairs_by_index`
/// without `all_pairs`).
pub fn frame_pairs(n: usize, delta: usize) -> Vec<(usize, usize)> {
    let ids: Vec<usize> = (0..n).step_by(delta.max(1)).collect();
    ids.windows(2).map(|w| (w[0], w[1])).collect()
}

/// ov_eval's segment end points: for each start i, the index j ≥ i whose accumulated
/// ground-truth distance is nearest to d_i + `length`, if that difference is below
/// `max_dist_diff` (first such index on ties).
pub fn segment_pairs(gt: &[SE3<f64>], length: f64, max_dist_diff: f64) -> Vec<(usize, usize)> {
    let dist = path_distances(gt.len(), |k| gt[k]);
    segment_pairs_of(&dist, length, max_dist_diff)
}

/// Accumulated distance along the `n` poses `gt(k)`, m (0 at the first).
pub fn path_distances(n: usize, gt: impl Fn(usize) -> SE3<f64>) -> Vec<f64> {
    let mut dist = Vec::with_capacity(n);
    let mut acc = 0.0;
    let mut prev: Option<SE3<f64>> = None;
    for k in 0..n {
        let p = gt(k);
        if let Some(q) = prev {
            acc += (p.t - q.t).norm();
        }
        dist.push(acc);
        prev = Some(p);
    }
    dist
}

/// [`segment_pairs`] from the accumulated distances [`path_distances`].
pub fn segment_pairs_of(dist: &[f64], length: f64, max_dist_diff: f64) -> Vec<(usize, usize)> {
    (0..dist.len())
        .filter_map(|i| segment_end(dist, i, length, max_dist_diff).map(|j| (i, j)))
        .collect()
}

/// The end of the segment of `length` starting at `i` (see [`segment_pairs`]), if any.
pub fn segment_end(dist: &[f64], i: usize, length: f64, max_dist_diff: f64) -> Option<usize> {
    let target = dist[i] + length;
    let tail = &dist[i..];
    // Distances are non-decreasing: the nearest is at the crossing of `target`.
    let k = tail.partition_point(|&d| d < target);
    let mut best: Option<(usize, f64)> = None;
    if k > 0 {
        // First index of the plateau holding tail[k − 1] (strict `<` keeps the first).
        let v = tail[k - 1];
        let lo = tail.partition_point(|&d| d < v);
        best = Some((lo, (v - target).abs()));
    }
    if k < tail.len() {
        let e = (tail[k] - target).abs();
        if best.is_none_or(|(_, b)| e < b) {
            best = Some((k, e));
        }
    }
    best.and_then(|(j, e)| (e < max_dist_diff).then_some(i + j))
}

/// Quadratic form eᵀ P⁻¹ e by Cholesky; `None` if P is not positive definite.
pub fn mahalanobis_sq(e: &Vector3<f64>, p: &[[f64; 3]; 3]) -> Option<f64> {
    let m = Matrix3::from_fn(|r, c| p[r][c]);
    let ch = m.cholesky()?;
    let v = e.dot(&ch.solve(e));
    v.is_finite().then_some(v)
}

/// Orientation error of ov_eval's NEES, e_R = −Log(R_GtoI,gt R_GtoI,estᵀ) = Log(R_estᵀ R_gt)
/// (body frame, R_gt = R_est Exp(e_R)).
pub fn ori_error(gt: &SE3<f64>, est: &SE3<f64>) -> Vector3<f64> {
    (est.r.inverse() * gt.r).log()
}
