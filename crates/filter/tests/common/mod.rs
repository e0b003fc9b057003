//! Shared by the integration tests and the `filter_stream` example: drives a [`filter::Filter`]
//! over a measurement stream (the back-end contract: a frame is handed over once an IMU sample
//! past its time has arrived) and evaluates it against the ground truth.
#![allow(dead_code)]

use backend::{Backend, Estimate, GroundTruth};
use filter::{Filter, FilterConfig};
use measurement::{FeatureFrame, Measurement};
use nalgebra::{Matrix3, Vector3};
use sqrt::SqrtScalar;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Figures of one run.
#[derive(Clone, Debug, Default)]
pub struct RunFigures {
    pub frames: usize,
    pub rmse_deg: f64,
    pub rmse_m: f64,
    pub nees_ori: f64,
    pub nees_pos: f64,
    pub final_err_deg: f64,
    pub final_err_m: f64,
    pub ms_median: f64,
    pub ms_mean: f64,
    pub ms_p95: f64,
    pub stages: Vec<(String, f64, u64)>,
    pub counters: Vec<(String, u64)>,
    pub time_offset_ms: f64,
    pub extr_err_mm: f64,
    pub extr_err_deg: f64,
    pub cond_f_median: f64,
    pub slam_final: usize,
    pub intr_err: Vec<f64>,
}

pub fn load_gt(root: &Path) -> GroundTruth {
    let rows = trajectory::read_euroc_states(&root.join("state_groundtruth_estimate0/data.csv"))
        .expect("ground truth");
    GroundTruth::new(rows)
}

fn handle<S: SqrtScalar>(
    f: &mut Filter<S>,
    fr: &FeatureFrame,
    times: &mut Vec<f64>,
    est: &mut Vec<Estimate<S>>,
) {
    let t = Instant::now();
    let e = f.add_frame(fr).expect("frame");
    times.push(t.elapsed().as_secs_f64() * 1e3);
    if let Some(e) = e {
        est.push(e);
    }
}

/// Runs the filter over the stream at `root` (optionally only the first `max_s` seconds),
/// with `rig` replacing the stream's calibration (the truth is still taken from the stream).
pub fn run_stream<S: SqrtScalar>(
    root: &Path,
    cfg: FilterConfig,
    max_s: Option<f64>,
    rig: Option<calib::Rig>,
) -> RunFigures {
    let ds = datasets::Dataset::open(root).expect("open stream");
    let true_rig = ds.info().rig.clone().expect("rig");
    let rig = rig.unwrap_or_else(|| true_rig.clone());
    let gt = load_gt(root);
    let mut f = Filter::<S>::new(cfg, &rig, Some(gt.clone())).expect("filter");
    let mut pending: Option<FeatureFrame> = None;
    let mut times = Vec::new();
    let mut est = Vec::new();
    let mut t0: Option<i64> = None;
    for m in ds.measurements().expect("measurements") {
        let m = m.expect("measurement");
        let t = m.t_ns();
        if let (Some(s), Some(t0)) = (max_s, t0)
            && (t - t0) as f64 * 1e-9 > s
        {
            break;
        }
        t0.get_or_insert(t);
        match m {
            Measurement::Imu(s) => {
                f.add_imu(&s).expect("imu");
                // a frame is handed over once the IMU reached its IMU-clock time (camera time
                // plus the filter's current time offset, as the pipeline does)
                let off = f.time_offset_ns().unwrap_or(0);
                if let Some(fr) = pending.take_if(|fr| s.t_ns >= fr.t_ns + off) {
                    handle(&mut f, &fr, &mut times, &mut est);
                }
            }
            Measurement::Features(fr) => {
                if let Some(p) = pending.take() {
                    handle(&mut f, &p, &mut times, &mut est);
                }
                pending = Some(fr);
            }
            Measurement::Images(_) => {}
        }
    }
    evaluate(&f, &gt, &est, &times, &true_rig)
}

/// RMSE without alignment (ov_eval: |Log(R_estᵀR_gt)|, |p_gt − p_est|), NEES from `pose_cov`.
pub fn evaluate<S: SqrtScalar>(
    f: &Filter<S>,
    gt: &GroundTruth,
    est: &[Estimate<S>],
    times: &[f64],
    true_rig: &calib::Rig,
) -> RunFigures {
    let (mut se_r, mut se_p, mut nees_r, mut nees_p) = (0.0, 0.0, 0.0, 0.0);
    let (mut n, mut n_nees) = (0usize, 0usize);
    let mut last = (0.0, 0.0);
    for e in est {
        let Some(g) = gt.state_at::<f64>(e.t_ns) else {
            continue;
        };
        let r_est = e.state.t_w_i.r.cast::<f64>();
        let p_est = e.state.t_w_i.t.map(|v| v.f64());
        let dphi = (g.t_w_i.r * r_est.inverse()).log();
        let dp: Vector3<f64> = g.t_w_i.t - p_est;
        let (er, ep) = (dphi.norm().to_degrees(), dp.norm());
        if std::env::var("FILTER_TRACE").is_ok() && n % 50 == 0 {
            let d = dphi.map(|v| v.to_degrees());
            eprintln!(
                "t {:.1} ori err {:.3} deg [{:.3} {:.3} {:.3}] pos err {:.3} m",
                (e.t_ns - est[0].t_ns) as f64 * 1e-9,
                er,
                d.x,
                d.y,
                d.z,
                ep
            );
        }
        se_r += er * er;
        se_p += ep * ep;
        n += 1;
        last = (er, ep);
        if let Some(c) = &e.pose_cov {
            let cp = Matrix3::from_fn(|i, j| c[i][j]);
            let cr = Matrix3::from_fn(|i, j| c[3 + i][3 + j]);
            if let (Some(ip), Some(ir)) = (cp.try_inverse(), cr.try_inverse()) {
                nees_p += dp.dot(&(ip * dp));
                nees_r += dphi.dot(&(ir * dphi));
                n_nees += 1;
            }
        }
    }
    let mut sorted = times.to_vec();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| {
        sorted
            .get(((sorted.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let d = f.diagnostics();
    let mut cond: Vec<f64> = d
        .series
        .get("cond_f")
        .or_else(|| d.series.get("cond_r"))
        .map(|s| s.iter().map(|x| x.1).collect())
        .unwrap_or_default();
    cond.sort_by(|a, b| a.total_cmp(b));
    let de = true_rig.cameras[0].t_i_c.inverse() * f.extrinsics(0);
    RunFigures {
        frames: n,
        rmse_deg: (se_r / n.max(1) as f64).sqrt(),
        rmse_m: (se_p / n.max(1) as f64).sqrt(),
        nees_ori: nees_r / n_nees.max(1) as f64,
        nees_pos: nees_p / n_nees.max(1) as f64,
        final_err_deg: last.0,
        final_err_m: last.1,
        ms_median: q(0.5),
        ms_mean: times.iter().sum::<f64>() / times.len().max(1) as f64,
        ms_p95: q(0.95),
        stages: d
            .stages
            .iter()
            .map(|(k, v)| (k.clone(), v.total_ms, v.count))
            .collect(),
        counters: d.counters.iter().map(|(k, v)| (k.clone(), *v)).collect(),
        time_offset_ms: (f.time_offset_s() - true_rig.time_offset_ns as f64 * 1e-9) * 1e3,
        extr_err_mm: de.t.norm() * 1e3,
        extr_err_deg: de.r.log().norm().to_degrees(),
        cond_f_median: cond.get(cond.len() / 2).copied().unwrap_or(f64::NAN),
        slam_final: f.slam_count(),
        intr_err: f
            .intrinsics(0)
            .iter()
            .zip(true_rig.cameras[0].camera.params())
            .map(|(a, b)| a - b)
            .collect(),
    }
}

/// `../shared/data/streams/NAME`; `None` (skip) only when the data root is absent and
/// `ROOTVIO_REQUIRE_DATA` is unset, a failure when the stream is missing (see [`shared_data::path`]).
#[track_caller]
pub fn stream_root(name: &str) -> Option<PathBuf> {
    let p = shared_data::path(&format!("streams/{name}"))?;
    let f = p.join("cam0/features.csv");
    assert!(f.is_file(), "{} missing from the shared data", f.display());
    Some(p)
}
