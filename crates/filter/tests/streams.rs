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
