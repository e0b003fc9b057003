//! Fault injection (issue 16 item 1): a simulated sequence is copied and corrupted with one
//! fault at a known time ([`rootvio::cmd_corrupt`], also `rootvio corrupt`), and `rootvio run`
//! (from the ground truth, `--init gt`, so that ATEs compare) must exit 0, write no NaN, count
//! the fault in the report, and either recover (the ATE after the fault within 2× the clean
//! run's) or reset and say so in the report's events.
//!
//! "ATE after the fault": the RMSE of the estimates from the end of the fault's window to the
//! end of the run, SE(3)-aligned on that part alone, for the corrupted and the clean run alike.
//!
//! `every_fault_is_survived_and_counted` runs one of each on a 20 s stream (both back ends in
//! f32, a few in f64); `fault_matrix` (ignored: `cargo test --release --test faults --
//! --ignored --nocapture`) runs every fault × back end × precision, on the stream and on a
//! rendered 30 s EuRoC sequence for the image faults (at 10 s), and prints the table.
//!
//! Why 30 s: after 2 s without images the first new frame is IMU-only prediction (the smoother's
//! off by 16 mm after the segment's alignment, the clean run by 0.4 mm); over the 5 s after a
//! fault at 5 s of a 12 s sequence that one frame alone made the RMSE 3× the clean run's 0.6 mm,
//! and the same 0.2 s gap at 3, 5, 6 or 8 s gave 0.9–2.5× (one drift realization each).

use rootvio::cmd_corrupt::{FaultName, FaultSpec, Injected, corrupt};
use std::path::{Path, PathBuf};
use trajectory::Trajectory;

mod common;
use common::rootvio;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn simulate(out: &Path, format: &str, duration: &str) {
    let o = rootvio(&[
        "simulate",
        "--out",
        s(out),
        "--format",
        format,
        "--duration",
        duration,
        "--seed",
        "7",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn ground_truth(ds: &Path) -> Trajectory {
    let p = [
        "state_groundtruth_estimate0",
        "mav0/state_groundtruth_estimate0",
    ]
    .iter()
    .map(|d| ds.join(d).join("data.csv"))
    .find(|p| p.is_file())
    .expect("ground truth");
    trajectory::read_euroc(&p).unwrap()
}

/// One run: the report, the trajectory, whether every number of it is finite.
struct Run {
    report: serde_json::Value,
    traj: Trajectory,
    finite: bool,
}

fn run(ds: &Path, backend: &str, precision: &str) -> Run {
    let tag = format!("{backend}-{precision}");
    let report = ds.with_extension(format!("{tag}.json"));
    let traj = ds.with_extension(format!("{tag}.tum"));
    let o = rootvio(&[
        "run",
        "--dataset",
        s(ds),
        "--backend",
        backend,
        "--precision",
        precision,
        "--init",
        "gt",
        "--quiet",
        "--report",
        s(&report),
        "--out-traj",
        s(&traj),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{}: {err}", ds.display());
    assert!(!err.contains("panicked"), "{err}");
    let text = std::fs::read_to_string(&traj).unwrap();
    let finite = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .flat_map(str::split_whitespace)
        .all(|v| v.parse::<f64>().is_ok_and(f64::is_finite));
    let report = std::fs::read_to_string(&report).unwrap();
    assert!(!report.contains("NaN"), "{report}");
    Run {
        report: serde_json::from_str(&report).unwrap(),
        traj: trajectory::read_tum(&traj).unwrap(),
        finite,
    }
}

/// RMSE of the estimates from `t_ns` on, SE(3)-aligned on them.
fn ate_after(gt: &Trajectory, est: &Trajectory, t_ns: i64) -> f64 {
    let poses = est
        .poses
        .iter()
        .filter(|p| p.t_ns >= t_ns)
        .cloned()
        .collect();
    let opt = eval::EvalOptions {
        align: eval::AlignMode::Se3,
        ..Default::default()
    };
    match eval::evaluate(gt, &Trajectory::from_poses(poses), &opt) {
        Ok(ev) => ev.report.ate.map_or(f64::INFINITY, |a| a.rmse_m),
        Err(_) => f64::INFINITY,
    }
}

fn counter(r: &serde_json::Value, section: &str, key: &str) -> u64 {
    r[section][key].as_u64().unwrap_or(0)
}

/// The report's count of the fault (what the assertion needs), given the clean run's report.
fn fault_count(
    kind: FaultName,
    images: bool,
    backend: &str,
    r: &serde_json::Value,
    clean: &serde_json::Value,
) -> u64 {
    let f = |k: &str| counter(r, "faults", k);
    match kind {
        FaultName::ImuGap => f("imu_gap") + f("imu_dropout"),
        FaultName::NanImu => f("imu_nonfinite"),
        FaultName::DropFrames => f("frame_gap"),
        FaultName::DupFrames => f("duplicate_frame"),
        FaultName::FreezeCamera => f("frozen_frame"),
        FaultName::LoseFeatures if images => f("no_features"),
        FaultName::LoseFeatures => f("frame_gap"),
        FaultName::TimeBackwards => f("time_backwards"),
        // the back ends' rejections in the report's faults, beyond the clean run's
        FaultName::Outliers => {
            let key = if backend == "filter" {
                "outlier_tracks"
            } else {
                "outlier_observations"
            };
            f(key).saturating_sub(counter(clean, "faults", key))
        }
    }
}

/// The smallest count that says the fault was seen.
fn expected_count(spec: &FaultSpec, inj: &Injected) -> u64 {
    match spec.kind {
        FaultName::NanImu => spec.count as u64,
        FaultName::DropFrames | FaultName::DupFrames => spec.count as u64,
        // at least half of the moved observations rejected
        FaultName::Outliers => inj.changed as u64 / 2,
        _ => 1,
    }
}

/// One line of the table.
struct Row {
    name: String,
    backend: String,
    precision: String,
    clean: f64,
    after: f64,
    whole: f64,
    reset: bool,
    finite: bool,
    counted: bool,
    faults: String,
}

impl Row {
    fn ratio(&self) -> f64 {
        self.after / self.clean
    }

    fn ok(&self) -> bool {
        self.finite && self.counted && (self.ratio() <= 2.0 || self.reset)
    }

    fn line(&self) -> String {
        format!(
            "| {} | {} | {} | {:.4} | {:.4} | {:.2} | {:.4} | {} | {} | {} |",
            self.name,
            self.backend,
            self.precision,
            self.clean,
            self.after,
            self.ratio(),
            self.whole,
            match (self.ratio() <= 2.0, self.reset) {
                (_, true) => "reset",
                (true, false) => "recovered",
                (false, false) => "NOT RECOVERED",
            },
            if self.finite { "yes" } else { "NO" },
            self.faults,
        )
    }
}

const HEADER: &str = "| fault | back end | prec | clean ATE after [m] | ATE after fault [m] | \
                      ratio | whole-run ATE [m] | outcome | NaN-free | fault counters |\n\
                      |---|---|---|---|---|---|---|---|---|---|";

/// Runs every `(spec, back end, precision)` on corruptions of `base` under `root`.
fn matrix(
    base: &Path,
    root: &Path,
    specs: &[(String, FaultSpec)],
    combos: &[(&str, &str)],
) -> Vec<Row> {
    let images = base.join("mav0").is_dir();
    let gt = ground_truth(base);
    let mut rows = Vec::new();
    let mut corrupted: Vec<(PathBuf, Injected)> = Vec::new();
    for (k, (name, spec)) in specs.iter().enumerate() {
        let out = root.join(format!(
            "{}-{k}",
            base.file_name().unwrap().to_string_lossy()
        ));
        let inj = corrupt(base, &out, spec).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(inj.changed > 0, "{name}: {}", inj.summary);
        corrupted.push((out, inj));
    }
    for &(backend, precision) in combos {
        let clean = run(base, backend, precision);
        assert!(clean.finite);
        for ((name, spec), (ds, inj)) in specs.iter().zip(&corrupted) {
            let r = run(ds, backend, precision);
            let t = inj.t_end_ns;
            let reset = r.report["events"]
                .as_array()
                .unwrap()
                .iter()
                .any(|e| e.as_str().is_some_and(|e| e.starts_with("reset:")));
            let count = fault_count(spec.kind, images, backend, &r.report, &clean.report);
            let mut faults = r.report["faults"].to_string();
            if spec.kind == FaultName::Outliers {
                faults = format!("{faults} +{count} outliers rejected of {}", inj.changed);
            }
            rows.push(Row {
                name: name.clone(),
                backend: backend.into(),
                precision: precision.into(),
                clean: ate_after(&gt, &clean.traj, t),
                after: ate_after(&gt, &r.traj, t),
                whole: r.report["ate"]["rmse_m"].as_f64().unwrap_or(f64::NAN),
                reset,
                finite: r.finite,
                counted: count >= expected_count(spec, inj),
                faults,
            });
        }
    }
    rows
}

fn spec(kind: FaultName, at_s: f64) -> (String, FaultSpec) {
    (kind.key().to_string(), FaultSpec::new(kind, at_s, 11))
}

fn imu_gap(at_s: f64, d: f64) -> (String, FaultSpec) {
    let mut f = FaultSpec::new(FaultName::ImuGap, at_s, 11);
    f.duration_s = d;
    (format!("imu-gap {d} s"), f)
}

fn report(rows: &[Row]) -> String {
    let mut t = String::from(HEADER);
    for r in rows {
        t.push('\n');
        t.push_str(&r.line());
    }
    t
}

fn assert_all_ok(rows: &[Row]) {
    let table = report(rows);
    println!("{table}");
    let bad: Vec<String> = rows.iter().filter(|r| !r.ok()).map(Row::line).collect();
    assert!(bad.is_empty(), "failed:\n{}\n\n{table}", bad.join("\n"));
}

#[test]
fn every_fault_is_survived_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path().join("stream");
    simulate(&base, "stream", "20");
    let mut specs: Vec<(String, FaultSpec)> = FaultName::ALL
        .iter()
        .filter(|k| **k != FaultName::ImuGap)
        .map(|k| spec(*k, 8.0))
        .collect();
    specs.push(imu_gap(8.0, 0.5));
    specs.push(imu_gap(8.0, 1.5)); // over 1 s: the back end resets
    let mut rows = matrix(
        &base,
        tmp.path(),
        &specs,
        &[("smoother", "f32"), ("filter", "f32")],
    );
    // f64: the faults that reach the IMU integration
    let f64_specs: Vec<(String, FaultSpec)> = vec![
        spec(FaultName::NanImu, 8.0),
        spec(FaultName::TimeBackwards, 8.0),
        imu_gap(8.0, 1.5),
    ];
    let root = tmp.path().join("f64");
    std::fs::create_dir_all(&root).unwrap();
    rows.extend(matrix(
        &base,
        &root,
        &f64_specs,
        &[("smoother", "f64"), ("filter", "f64")],
    ));
    assert_all_ok(&rows);
    // the long gap reset the back end, and said so
    assert!(
        rows.iter()
            .filter(|r| r.name == "imu-gap 1.5 s")
            .all(|r| r.reset)
    );
}

#[test]
#[ignore = "the full table, ~4 min in release: cargo test --release --test faults -- --ignored --nocapture"]
fn fault_matrix() {
    let tmp = tempfile::tempdir().unwrap();
    let combos = [
        ("smoother", "f32"),
        ("smoother", "f64"),
        ("filter", "f32"),
        ("filter", "f64"),
    ];
    let base = tmp.path().join("stream");
    simulate(&base, "stream", "20");
    let mut specs: Vec<(String, FaultSpec)> = [0.1, 0.5, 0.9, 1.5, 2.0]
        .iter()
        .map(|d| imu_gap(8.0, *d))
        .collect();
    specs.extend(
        FaultName::ALL
            .iter()
            .filter(|k| **k != FaultName::ImuGap)
            .map(|k| spec(*k, 8.0)),
    );
    let mut rows = matrix(&base, tmp.path(), &specs, &combos);
    // a rendered EuRoC-like sequence: the image faults (and the IMU ones through the image path)
    let base = tmp.path().join("euroc");
    simulate(&base, "euroc", "30");
    let specs: Vec<(String, FaultSpec)> = [
        FaultName::FreezeCamera,
        FaultName::LoseFeatures,
        FaultName::DropFrames,
        FaultName::DupFrames,
        FaultName::TimeBackwards,
        FaultName::NanImu,
    ]
    .iter()
    .map(|k| {
        let (n, f) = spec(*k, 10.0);
        (format!("{n} (images)"), f)
    })
    .chain([imu_gap(10.0, 0.5)].map(|(n, f)| (format!("{n} (images)"), f)))
    .collect();
    rows.extend(matrix(&base, tmp.path(), &specs, &combos));
    assert_all_ok(&rows);
}
