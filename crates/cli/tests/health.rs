//! Long-run health (issue 16 items 3 and 6): the report's `health` and `resources` sections on
//! a short stream, with the f32 square-root forms (filter SRF, smoother sqrt prior) positive
//! definite throughout; and, behind `#[ignore]`, the many-seed measurement.

use std::path::Path;

mod common;
use common::{ok, rootvio};

fn simulate(dir: &Path, secs: &str, seed: &str) {
    let o = rootvio(&[
        "simulate",
        "--out",
        dir.to_str().unwrap(),
        "--format",
        "stream",
        "--duration",
        secs,
        "--seed",
        seed,
        "--quiet",
    ]);
    ok(&o, "simulate");
}

fn report(ds: &Path, out: &Path, args: &[&str]) -> serde_json::Value {
    let mut a = vec![
        "run",
        "--dataset",
        ds.to_str().unwrap(),
        "--precision",
        "f32",
        "--report",
        out.to_str().unwrap(),
        "--quiet",
    ];
    a.extend_from_slice(args);
    let o = rootvio(&a);
    ok(&o, &format!("run {args:?}"));
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

/// `health[name]`: sampled, never non-finite, never at or below zero, smallest value positive.
fn assert_positive(v: &serde_json::Value, name: &str, min_samples: u64) {
    let h = &v["health"][name];
    assert!(h["samples"].as_u64().unwrap() >= min_samples, "{name}: {h}");
    assert_eq!(h["not_positive"], 0, "{name}: {h}");
    assert_eq!(h["non_finite"], 0, "{name}: {h}");
    assert!(h["min"].as_f64().unwrap() > 0.0, "{name}: {h}");
}

/// The health and resources fields exist and the f32 square-root forms stay positive definite
/// on a 25 s stereo stream (250 frames); the EKF's fields exist too (its health is measured,
/// not asserted).
#[test]
fn f32_square_root_forms_stay_positive_definite_and_the_report_says_so() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("s");
    simulate(&ds, "25", "7");
    let r = d.path().join("r.json");

    let v = report(&ds, &r, &["--backend", "filter", "--update", "pqr"]);
    assert_eq!(v["variant"], "srf-pqr");
    assert_positive(&v, "srf_min_abs_diag_u", 200);
    // every 100 frames: (σ_min/σ_max)² of U, never negative by construction
    assert_positive(&v, "cov_rel_min_eig", 2);
    assert!(
        v["counters"].get("cov_indefinite").is_none(),
        "{}",
        v["counters"]
    );
    // less than a minute of data: one resource sample, at the end, no growth ratio
    let res = &v["resources"];
    let pm = res["per_minute"].as_array().unwrap();
    assert_eq!(pm.len(), 1, "{res}");
    assert!(pm[0]["frames"].as_u64().unwrap() > 200, "{res}");
    assert!(
        pm[0]["backend_ms_per_frame"].as_f64().unwrap() > 0.0,
        "{res}"
    );
    assert!(res.get("rss_growth_after_first_minute").is_none(), "{res}");
    if cfg!(target_os = "linux") {
        let (rss, peak) = (
            pm[0]["rss_mb"].as_f64().unwrap(),
            res["peak_rss_mb"].as_f64().unwrap(),
        );
        assert!(rss > 1.0 && peak >= rss, "{res}");
    }

    let v = report(&ds, &r, &["--backend", "smoother"]);
    assert_eq!(v["variant"], "ns/sqrt");
    assert_positive(&v, "prior_rel_min_eig", 20);

    let v = report(&ds, &r, &["--backend", "filter", "--update", "ekf"]);
    for k in ["ekf_min_diag_p", "cov_rel_min_eig"] {
        assert!(v["health"][k]["samples"].as_u64().unwrap() > 0, "{k}");
    }
}

/// The measurement of the closing note: `ROOTVIO_HEALTH_SEEDS` (default 50) seeds of a 3-minute
/// stream, the f32 SRF and sqrt smoother positive definite in every run. The four-variant table
/// (with the EKF and SC baselines' failures) comes from `rootvio batch` over the same streams:
/// `rootvio batch datasets/batch/health50.toml --out OUT --jobs 2`.
#[test]
#[ignore = "many minutes: ROOTVIO_HEALTH_SEEDS=50 cargo test --release -p rootvio --test health -- --ignored --nocapture"]
fn f32_square_root_forms_stay_positive_definite_over_many_seeds() {
    let seeds: u64 = std::env::var("ROOTVIO_HEALTH_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let d = tempfile::tempdir().unwrap();
    for seed in 1..=seeds {
        let ds = d.path().join(format!("s{seed}"));
        simulate(&ds, "180", &seed.to_string());
        let r = d.path().join("r.json");
        let f = report(&ds, &r, &["--backend", "filter"]);
        assert_positive(&f, "srf_min_abs_diag_u", 1700);
        assert_positive(&f, "cov_rel_min_eig", 17);
        let s = report(&ds, &r, &["--backend", "smoother"]);
        assert_positive(&s, "prior_rel_min_eig", 100);
        println!(
            "seed {seed}: SRF min |U_ii| {:.3e}, rel λ_min {:.3e}; sqrt prior rel λ_min {:.3e}",
            f["health"]["srf_min_abs_diag_u"]["min"].as_f64().unwrap(),
            f["health"]["cov_rel_min_eig"]["min"].as_f64().unwrap(),
            s["health"]["prior_rel_min_eig"]["min"].as_f64().unwrap()
        );
        std::fs::remove_dir_all(&ds).unwrap();
    }
}
