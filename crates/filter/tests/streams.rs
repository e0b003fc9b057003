//! The filter on measurement streams: a short simulated stream meets an RMSE gate, and the
//! shared `udel_gore_mono` stream (OpenVINS: 0.141° / 0.049 m without alignment) when present.

mod common;

use filter::{FilterConfig, UpdateKind};

fn simulated(secs: f64, mono: bool) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sim::SimConfig::new(sim::OutputFormat::Stream);
    cfg.duration_s = Some(secs);
    cfg.mono = mono;
    sim::simulate(&cfg, dir.path(), &|_, _| {}).unwrap();
    dir
}

fn report(name: &str, f: &common::RunFigures) {
    eprintln!(
        "{name}: {} frames, RMSE {:.4} deg {:.4} m, NEES ori {:.2} pos {:.2}, {:.2} ms/frame median",
        f.frames, f.rmse_deg, f.rmse_m, f.nees_ori, f.nees_pos, f.ms_median
    );
}

#[test]
fn simulated_stream_meets_rmse_gate() {
    let dir = simulated(20.0, true);
    let mut ekf64 = None;
    for kind in [
        UpdateKind::Pqr,
        UpdateKind::Llt,
        UpdateKind::Ekf,
        UpdateKind::Srif,
    ] {
        let cfg = FilterConfig {
            update: kind,
            ..FilterConfig::default()
        };
        let f = common::run_stream::<f64>(dir.path(), cfg.clone(), None, None);
        report(kind.label(), &f);
        if kind == UpdateKind::Ekf {
            ekf64 = Some(f.clone());
        }
        if kind == UpdateKind::Srif {
            // the information form is the EKF in exact arithmetic: in f64 the runs agree
            let e = ekf64.as_ref().expect("EKF ran first");
            assert!(
                (f.rmse_m - e.rmse_m).abs() < 1e-6 * e.rmse_m
                    && (f.rmse_deg - e.rmse_deg).abs() < 1e-6 * e.rmse_deg,
                "SRIF {f:?} vs EKF {e:?}"
            );
            continue;
        }
        assert!(f.frames > 150, "{}", f.frames);
        assert!(f.rmse_m < 0.15 && f.rmse_deg < 0.5, "{kind:?}: {f:?}");
        if kind != UpdateKind::Ekf {
            let g = common::run_stream::<f32>(dir.path(), cfg, None, None);
            report(&format!("{} f32", kind.label()), &g);
            assert!(g.rmse_m < 0.15 && g.rmse_deg < 0.5, "{kind:?} f32: {g:?}");
        }
    }
}

#[test]
fn udel_gore_mono_first_60_s() {
    let Some(root) = common::stream_root("udel_gore_mono") else {
        return;
    };
    let f = common::run_stream::<f64>(&root, FilterConfig::default(), Some(60.0), None);
    report("udel_gore_mono 60 s f64", &f);
    assert!(f.frames > 500);
    // OpenVINS over the whole run: 0.141 deg / 0.049 m; a loose gate on the first minute
    assert!(f.rmse_deg < 0.3 && f.rmse_m < 0.1, "{f:?}");
    let g = common::run_stream::<f32>(&root, FilterConfig::default(), Some(60.0), None);
    report("udel_gore_mono 60 s f32", &g);
    assert!(g.rmse_deg < 0.3 && g.rmse_m < 0.1, "{g:?}");
}

/// A SLAM feature's re-observations in both cameras are gated together, as OpenVINS does: one
/// χ² test of 2N dof per feature and frame (not one per camera, which rejects a feature about
/// twice as often and drops it after two failures), and with the true pixel noise the 95 %
/// gate rejects about 5 % of them.
#[test]
fn slam_reobservations_are_gated_per_feature_at_the_95_percent_quantile() {
    let dir = simulated(20.0, false);
    let f = common::run_stream::<f64>(dir.path(), FilterConfig::default(), None, None);
    let c = |k: &str| {
        f.counters
            .iter()
            .find(|(n, _)| n == k)
            .map_or(0, |(_, v)| *v) as f64
    };
    let (tests, obs, rejected) = (
        c("slam_chi2_tests"),
        c("slam_chi2_tested_observations"),
        c("chi2_rejected_slam"),
    );
    eprintln!("SLAM χ²: {tests} tests of {obs} observations, {rejected} rejected");
    assert!(tests > 1000.0, "{:?}", f.counters);
    // stereo: most features are seen by both cameras, each test covers ~2 observations
    assert!(obs > 1.7 * tests, "{tests} tests for {obs} observations");
    let rate = rejected / tests;
    assert!((0.02..0.09).contains(&rate), "rejection rate {rate}");
}

/// The time offset is estimated through the pipeline: on a stream simulated with a camera
/// clock 8 ms behind the IMU, a filter started from 0 ms converges to 8 ms. It did not while
/// the pipeline handed frames over at the starting offset: once the estimate passed it, the
/// filter cloned at the last IMU sample instead of at `t + t_d`, read the difference as more
/// offset and grew it (24 ms after 60 s, still rising).
#[test]
fn time_offset_converges_through_the_pipeline() {
    // the simulator's default stream rig (10 Hz camera, 400 Hz IMU), its left camera
    let mut rig = sim::rigs::euroc_rig(10.0, 400.0, imu::ImuNoise::SIM_DEFAULT);
    rig.cameras.truncate(1);
    rig.time_offset_ns = 8_000_000;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sim::SimConfig::new(sim::OutputFormat::Stream);
    cfg.duration_s = Some(20.0);
    cfg.mono = true;
    cfg.rig = Some(rig.clone());
    sim::simulate(&cfg, dir.path(), &|_, _| {}).unwrap();
    let ds = datasets::Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.info().rig.as_ref().unwrap().time_offset_ns, 8_000_000);
    rig.time_offset_ns = 0;
    let mut f = filter::Filter::<f64>::new(
        FilterConfig::default(),
        &rig,
        Some(common::load_gt(dir.path())),
    )
    .unwrap();
    let out = backend::run_pipeline(
        &mut f,
        ds.measurements().unwrap(),
        &backend::PipelineOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    let td_ms = f.time_offset_s() * 1e3;
    let clamped = backend::Backend::diagnostics(&f)
        .counters
        .get("frames_imu_clamped")
        .copied()
        .unwrap_or(0);
    eprintln!(
        "time offset 0 → {td_ms:.3} ms (true 8), {} frames, {clamped} cloned before their time",
        out.frames
    );
    assert!(out.frames > 150, "{}", out.frames);
    assert!((td_ms - 8.0).abs() < 0.5, "time offset {td_ms} ms");
    // only frames past the end of the IMU may be cloned early
    assert!(
        clamped <= 1,
        "{clamped} frames cloned at the last IMU sample"
    );
}
