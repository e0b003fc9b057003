//! The smoother end to end on simulated 60 s streams (issue 12 item 11): stereo VIO and stereo
//! VO reach ATE < 0.05 m, f32 and f64 agree to 1 %, the square-root f32 prior keeps its gauge
//! freedom, and gross outliers are removed without hurting the ATE.

use backend::{Backend, GroundTruth, PipelineMode, PipelineOptions, run_pipeline};
use measurement::Measurement;
use rand::{Rng, SeedableRng};
use smoother::{MargKind, Smoother, SmootherConfig};
use std::path::Path;
use std::sync::OnceLock;

struct Sim {
    _dir: tempfile::TempDir,
    path: std::path::PathBuf,
}

/// One 60 s stereo stream shared by the tests of this file.
fn stream() -> &'static Path {
    static S: OnceLock<Sim> = OnceLock::new();
    &S.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stream");
        let mut cfg = sim::SimConfig::new(sim::OutputFormat::Stream);
        cfg.duration_s = Some(60.0);
        cfg.seed = 3;
        sim::simulate(&cfg, &path, &|_, _| {}).expect("simulate");
        Sim { _dir: dir, path }
    })
    .path
}

struct Outcome {
    ate_m: f64,
    frames: usize,
    diag: backend::Diagnostics,
    /// The estimated poses as bits (time, translation, rotation matrix), for bit-equality.
    bits: Vec<(i64, Vec<u64>)>,
}

/// Runs the smoother on the stream; `corrupt` may change each feature frame.
fn run<S: sqrt::SqrtScalar>(
    cfg: SmootherConfig,
    vo: bool,
    corrupt: Option<&mut (dyn FnMut(&mut measurement::FeatureFrame) + Send)>,
) -> Outcome {
    let ds = datasets::Dataset::open(stream()).unwrap();
    let rig = ds.info().rig.clone().unwrap();
    let rows = trajectory::read_euroc_states(ds.info().ground_truth.as_ref().unwrap()).unwrap();
    let gt_traj = trajectory::Trajectory::from_poses(
        rows.iter()
            .map(|r| trajectory::StampedPose {
                t_ns: r.t_ns,
                pose: r.pose,
            })
            .collect(),
    );
    let mut sm = Smoother::<S>::new(cfg, &rig, vo, Some(GroundTruth::new(rows))).unwrap();
    let opts = PipelineOptions {
        mode: PipelineMode::SingleThread,
        vo,
        time_offset_ns: rig.time_offset_ns,
        stop: None,
        max_imu_gap_ns: backend::DEFAULT_MAX_IMU_GAP_NS,
        keep_estimates: true,
    };
    let mut corrupt = corrupt;
    let items = ds.measurements().unwrap().map(|m| {
        m.map(|mut m| {
            if let (Measurement::Features(f), Some(c)) = (&mut m, corrupt.as_mut()) {
                c(f);
            }
            m
        })
    });
    let out = run_pipeline(&mut sm, items, &opts, &mut |_| {}).unwrap();
    let est = backend::estimates_trajectory(&out.estimates);
    let ev = eval::evaluate(
        &gt_traj,
        &est,
        &eval::EvalOptions {
            align: eval::AlignMode::Se3,
            ..Default::default()
        },
    )
    .unwrap();
    let bits = out
        .estimates
        .iter()
        .map(|e| {
            let p = e.state.t_w_i.cast::<f64>();
            let r = p.r.matrix();
            let v = p.t.iter().chain(r.iter()).map(|x| x.to_bits());
            (e.t_ns, v.collect())
        })
        .collect();
    Outcome {
        ate_m: ev.report.ate.unwrap().rmse_m,
        frames: out.estimates.len(),
        diag: sm.diagnostics().clone(),
        bits,
    }
}

/// One and two worker threads give bit-identical trajectories (fixed chunking and ordered
/// reductions in the RCS, costs summed in landmark order), and so do repeated runs.
#[test]
fn one_and_two_threads_are_bit_identical() {
    let with = |threads| SmootherConfig {
        threads,
        ..SmootherConfig::default()
    };
    let a = run::<f32>(with(1), false, None);
    let b = run::<f32>(with(2), false, None);
    let c = run::<f32>(with(2), false, None);
    assert!(a.frames > 500 && a.bits.len() == a.frames);
    assert!(a.bits == b.bits, "1 vs 2 threads differ");
    assert!(b.bits == c.bits, "two runs with 2 threads differ");
}

fn max_gauge(d: &backend::Diagnostics, vo: bool) -> (f64, f64) {
    let mut gauge = 0.0f64;
    let mut obs = f64::INFINITY;
    for g in &d.gauge {
        let free = if vo {
            [g.de.x, g.de.y, g.de.z, g.de.roll, g.de.pitch, g.de.yaw]
        } else {
            [g.de.x, g.de.y, g.de.z, g.de.yaw, 0.0, 0.0]
        };
        gauge = free.iter().fold(gauge, |m, v| m.max(v.abs()));
        if !vo {
            obs = obs.min(g.de.roll.min(g.de.pitch));
        }
    }
    (gauge, obs)
}

#[test]
fn stereo_vio_f64_f32_and_gauge() {
    let a64 = run::<f64>(SmootherConfig::default(), false, None);
    let a32 = run::<f32>(SmootherConfig::default(), false, None);
    eprintln!(
        "VIO: ATE f64 {:.4} m, f32 {:.4} m over {} frames; counters {:?}",
        a64.ate_m, a32.ate_m, a64.frames, a64.diag.counters
    );
    assert!(a64.frames > 500);
    assert!(a64.ate_m < 0.05, "f64 ATE {}", a64.ate_m);
    assert!(a32.ate_m < 0.05, "f32 ATE {}", a32.ate_m);
    let d = (a32.ate_m - a64.ate_m).abs() / a64.ate_m;
    assert!(d < 0.01, "f32 vs f64 ATE differ by {:.2} %", 100.0 * d);
    // the square-root prior keeps the 4-DoF gauge in both precisions; roll and pitch are
    // observable (so the check can fail)
    for (name, o) in [("f64", &a64), ("f32", &a32)] {
        assert!(!o.diag.gauge.is_empty());
        let (gauge, obs) = max_gauge(&o.diag, false);
        eprintln!("sqrt-{name}: max |dE| along gauge {gauge:e}, min roll/pitch dE {obs:e}");
        // f64: absolute; f32: J carries IMU rows weighted ~1e4–1e5, so rounding of J alone
        // leaves |JΔ| ~ 1e-3 along the gauge; bounded relative to the observable directions
        if name == "f64" {
            assert!(gauge < 1e-6, "sqrt-f64 gauge cost change {gauge:e}");
        } else {
            assert!(
                gauge < 1e-4 * obs,
                "sqrt-f32 gauge cost change {gauge:e} vs {obs:e}"
            );
        }
        assert!(obs > 1.0, "roll/pitch must be observable: {obs:e}");
    }
}

#[test]
fn stereo_vo_reaches_5cm() {
    let cfg = SmootherConfig {
        min_frames_after_kf: 1,
        new_kf_keypoints_thresh: 0.8,
        ..Default::default()
    };
    let o = run::<f64>(cfg, true, None);
    eprintln!("VO: ATE {:.4} m over {} frames", o.ate_m, o.frames);
    assert!(o.ate_m < 0.05, "VO ATE {}", o.ate_m);
    let (gauge, _) = max_gauge(&o.diag, true);
    assert!(gauge < 1e-6, "VO gauge cost change {gauge:e}");
}

#[test]
fn gross_outliers_are_removed() {
    let clean = run::<f64>(SmootherConfig::default(), false, None);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut injected = 0u64;
    let mut corrupt = |f: &mut measurement::FeatureFrame| {
        for cam in &mut f.cams {
            for o in cam.iter_mut() {
                if rng.random_range(0.0..1.0) < 0.05 {
                    let r = rng.random_range(20.0..100.0);
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    o.uv[0] += r * a.cos();
                    o.uv[1] += r * a.sin();
                    injected += 1;
                }
            }
        }
    };
    let bad = run::<f64>(SmootherConfig::default(), false, Some(&mut corrupt));
    let removed = bad
        .diag
        .counters
        .get("outlier_observations")
        .copied()
        .unwrap_or(0)
        - clean
            .diag
            .counters
            .get("outlier_observations")
            .copied()
            .unwrap_or(0);
    eprintln!(
        "outliers: injected {injected}, removed {removed} more than the clean run; ATE clean {:.4} m, with outliers {:.4} m",
        clean.ate_m, bad.ate_m
    );
    assert!(injected > 1000);
    assert!(
        bad.ate_m < 1.1 * clean.ate_m,
        "ATE {:.4} with outliers vs {:.4} clean",
        bad.ate_m,
        clean.ate_m
    );
    assert!(
        removed as f64 > 0.7 * injected as f64,
        "removed {removed} of {injected}"
    );
}

#[test]
fn schur_f32_runs_and_is_reported() {
    // the SC-f32 baseline: whatever it shows, the run must not panic or emit NaN
    let cfg = SmootherConfig {
        marg: MargKind::Sc,
        ..Default::default()
    };
    let o = run::<f32>(cfg, false, None);
    let (gauge, _) = max_gauge(&o.diag, false);
    eprintln!(
        "SC-f32: ATE {:.4} m, max |dE| along gauge {gauge:e}",
        o.ate_m
    );
    assert!(o.ate_m.is_finite());
}
