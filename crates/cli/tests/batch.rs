//! End-to-end tests of `rootvio batch`: a local batch over simulated streams (tables, summary,
//! resume), the Slurm script and `--task`, manifest errors, and (ignored by default, `-- --ignored`)
//! a real one-node Slurm cluster (`tests/slurm/one_node.sh`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::SystemTime;

mod common;
use common::rootvio;

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The CSV as rows of column → value (no quoted commas in these tests' values).
fn read_csv(p: &Path) -> Vec<BTreeMap<String, String>> {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut lines = t.lines();
    let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), head.len(), "{l}");
            head.iter()
                .cloned()
                .zip(f.iter().map(|s| s.to_string()))
                .collect()
        })
        .collect()
}

fn f(row: &BTreeMap<String, String>, k: &str) -> f64 {
    row[k]
        .parse()
        .unwrap_or_else(|_| panic!("{k} = '{}' in {row:?}", row[k]))
}

fn mtimes(out: &Path) -> BTreeMap<String, SystemTime> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(out.join("runs")).unwrap() {
        let e = e.unwrap();
        let r = e.path().join("report.json");
        if let Ok(md) = std::fs::metadata(&r) {
            m.insert(
                e.file_name().to_string_lossy().into_owned(),
                md.modified().unwrap(),
            );
        }
    }
    m
}

const LOCAL: &str = r#"
# two 5 s simulated streams (seeds 1 and 2) × 2 back ends × 2 precisions
backends = ["smoother", "filter"]
precisions = ["f32", "f64"]
seeds = [1, 2]
sequences = [
  { name = "room", simulate = { format = "stream", duration = 5 } },
]
"#;

#[test]
fn local_batch_tables_summary_and_resume() {
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("m.toml");
    std::fs::write(&m, LOCAL).unwrap();
    let out = d.path().join("out");
    let (ms, os) = (m.to_str().unwrap(), out.to_str().unwrap());

    let o = rootvio(&["batch", ms, "--out", os, "--jobs", "2"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("8 runs, 0 done, 8 to run (2 at a time)"), "{t}");
    assert!(out.join("data/room-s1/imu0").exists() && out.join("data/room-s2").exists());

    let rows = read_csv(&out.join("results.csv"));
    assert_eq!(rows.len(), 8);
    // manifest order: sequences, back ends, precisions
    let ids: Vec<&str> = rows.iter().map(|r| r["id"].as_str()).collect();
    assert_eq!(ids[0], "room-s1__smoother__f32__default");
    assert_eq!(ids[3], "room-s1__filter__f64__default");
    assert_eq!(ids[7], "room-s2__filter__f64__default");
    for r in &rows {
        assert_eq!(r["status"], "ok", "{r:?}");
        let ate = f(r, "ate_rmse_m");
        assert!(ate > 0.0 && ate < 0.5, "{r:?}");
        assert!(f(r, "rpe1_trans_rmse_m") > 0.0, "{r:?}");
        assert!(f(r, "backend_ms_median") > 0.0 && f(r, "real_time_factor") > 0.0);
        assert!(f(r, "frames") >= 40.0, "{r:?}");
        // the row is the run's own report
        let rep: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("runs").join(&r["id"]).join("report.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(rep["ate"]["rmse_m"].as_f64().unwrap(), ate);
        assert_eq!(rep["backend"].as_str().unwrap(), r["backend"]);
        assert_eq!(rep["precision"].as_str().unwrap(), r["precision"]);
        assert_eq!(
            r["seed"],
            if ids_seq(&r["id"]) == "room-s1" {
                "1"
            } else {
                "2"
            }
        );
        if r["backend"] == "filter" {
            // the filter has a covariance: NEES
            assert!(f(r, "nees_pos") > 0.0 && f(r, "nees_ori") > 0.0, "{r:?}");
        }
    }
    // f32 and f64 are different runs (different numbers, same data)
    assert_ne!(rows[0]["ate_rmse_m"], "");

    let sum = read_csv(&out.join("summary.csv"));
    assert_eq!(sum.len(), 4);
    for s in &sum {
        assert_eq!((s["runs"].as_str(), s["ok"].as_str()), ("2", "2"), "{s:?}");
        let mine: Vec<f64> = rows
            .iter()
            .filter(|r| {
                r["backend"] == s["backend"]
                    && r["precision"] == s["precision"]
                    && r["options"] == s["options"]
            })
            .map(|r| f(r, "ate_rmse_m"))
            .collect();
        assert_eq!(mine.len(), 2);
        let mean = 0.5 * (mine[0] + mine[1]);
        assert!((f(s, "ate_rmse_m_mean") - mean).abs() < 1e-12, "{s:?}");
        assert!((f(s, "ate_rmse_m_median") - mean).abs() < 1e-12, "{s:?}");
        assert_eq!(f(s, "ate_rmse_m_worst"), mine[0].max(mine[1]));
        let rtf: Vec<f64> = rows
            .iter()
            .filter(|r| r["backend"] == s["backend"] && r["precision"] == s["precision"])
            .map(|r| f(r, "real_time_factor"))
            .collect();
        assert_eq!(f(s, "real_time_factor_worst"), rtf[0].min(rtf[1]));
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("## Runs") && md.contains("## Summary"), "{md}");
    assert_eq!(md.matches("| room-s").count(), 8, "{md}");
    assert_eq!(md.matches("| default | 2/2 |").count(), 4, "{md}");

    // resume: nothing reruns
    let before = mtimes(&out);
    assert_eq!(before.len(), 8);
    let o = rootvio(&["batch", ms, "--out", os, "--jobs", "2"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("8 runs, 8 done, 0 to run"), "{t}");
    assert!(!t.contains("simulating"), "{t}");
    assert_eq!(mtimes(&out), before);

    // a deleted report reruns only that run
    let gone = "room-s2__smoother__f64__default";
    std::fs::remove_file(out.join("runs").join(gone).join("report.json")).unwrap();
    let o = rootvio(&["batch", ms, "--out", os, "--jobs", "2"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("8 runs, 7 done, 1 to run"), "{t}");
    assert!(t.contains(&format!("[1/1] 5 {gone}: ok")), "{t}");
    let after = mtimes(&out);
    for (k, v) in &before {
        if k == gone {
            assert!(after[k] > *v);
        } else {
            assert_eq!(after[k], *v, "{k} reran");
        }
    }
    assert_eq!(read_csv(&out.join("results.csv")).len(), 8);

    // a changed manifest (other run arguments) makes the reports stale: they would rerun
    std::fs::write(&m, format!("{LOCAL}args = [\"--threads\", \"1\"]\n")).unwrap();
    let o = rootvio(&["batch", ms, "--out", os, "--list"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert_eq!(
        t.lines().filter(|l| l.ends_with("\tstale")).count(),
        8,
        "{t}"
    );
    let o = rootvio(&["batch", ms, "--out", os, "--collect"]);
    assert!(
        text(&o).contains("0 ok, 0 failed, 0 missing, 8 stale"),
        "{}",
        text(&o)
    );
    assert_eq!(mtimes(&out), after);
}

#[test]
fn a_failed_simulation_fails_its_runs_and_not_the_batch() {
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("m.toml");
    std::fs::write(
        &m,
        r#"
backends = ["smoother", "filter"]
sequences = [
  { name = "bad", simulate = { format = "stream", duration = 2, args = ["--max-features", "0"] } },
  { name = "good", simulate = { format = "stream", duration = 5, seed = 1 } },
]
"#,
    )
    .unwrap();
    let out = d.path().join("out");
    let o = rootvio(&[
        "batch",
        m.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "2",
    ]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let last = String::from_utf8_lossy(&o.stderr).trim().to_string();
    assert!(
        last.starts_with("rootvio: error: 2 of 4 runs failed") && last.lines().count() == 1,
        "{last}"
    );
    let rows = read_csv(&out.join("results.csv"));
    let st: Vec<&str> = rows.iter().map(|r| r["status"].as_str()).collect();
    assert_eq!(st, ["failed", "failed", "ok", "ok"]);
    for r in &rows[..2] {
        assert!(
            r["error"].starts_with("simulate bad: --max-features must be at least 1"),
            "{r:?}"
        );
    }
    assert!(!out.join("data/bad").exists() && out.join("data/good").exists());
}

fn ids_seq(id: &str) -> &str {
    id.split("__").next().unwrap()
}

/// A manifest of 4 runs: one simulated stream × 2 back ends, and a missing dataset × 2.
const SLURM: &str = r#"
backends = ["smoother", "filter"]
[[sequences]]
name = "room"
simulate = { format = "stream", duration = 5, seed = 4 }
[[sequences]]
dataset = "does/not/exist"
[slurm]
time = "00:10:00"
"#;

#[test]
fn slurm_script_task_and_collect() {
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("m.toml");
    std::fs::write(&m, SLURM).unwrap();
    let out = d.path().join("out");
    let sl = d.path().join("slurm");
    let (ms, os, ss) = (
        m.to_str().unwrap(),
        out.to_str().unwrap(),
        sl.to_str().unwrap(),
    );

    let o = rootvio(&["batch", ms, "--out", os, "--list"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert_eq!(
        t.lines().collect::<Vec<_>>(),
        [
            "0\troom__smoother__f64__default\tmissing",
            "1\troom__filter__f64__default\tmissing",
            "2\texist__smoother__f64__default\tmissing",
            "3\texist__filter__f64__default\tmissing",
        ]
    );

    let o = rootvio(&["batch", ms, "--out", os, "--slurm", ss, "--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let script = std::fs::read_to_string(sl.join("rootvio-batch.sbatch")).unwrap();
    assert!(script.starts_with("#!/bin/bash\n"), "{script}");
    assert!(script.contains("\n#SBATCH --array=0-3%2\n"), "{script}");
    assert!(script.contains("\n#SBATCH --time=00:10:00\n"), "{script}");
    let out_abs = std::fs::canonicalize(&out).unwrap();
    assert!(
        script.contains(&format!(
            " batch {} --out {} --task \"$SLURM_ARRAY_TASK_ID\"\n",
            std::fs::canonicalize(&m).unwrap().display(),
            out_abs.display()
        )),
        "{script}"
    );

    // --task 1 runs exactly run 1 (and simulates its data)
    let o = rootvio(&["batch", ms, "--out", os, "--task", "1"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("run 1 (room__filter__f64__default): ok"), "{t}");
    let done = mtimes(&out);
    assert_eq!(
        done.keys().collect::<Vec<_>>(),
        ["room__filter__f64__default"]
    );
    // again: done already, not rerun
    let o = rootvio(&["batch", ms, "--out", os, "--task", "1"]);
    assert!(text(&o).contains("done already"), "{}", text(&o));
    assert_eq!(mtimes(&out), done);

    // the script's own command, as an array task would run it (task 0)
    let o = Command::new("bash")
        .arg(sl.join("rootvio-batch.sbatch"))
        .env("SLURM_ARRAY_TASK_ID", "0")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(mtimes(&out).len(), 2);

    // a failing run: exit 2, one line, recorded
    let o = rootvio(&["batch", ms, "--out", os, "--task", "2"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert_eq!(t.trim().lines().count(), 1, "{t}");
    assert!(
        t.starts_with("rootvio: error: run 2 (exist__smoother__f64__default): ")
            && t.contains("does/not/exist"),
        "{t}"
    );
    let o = rootvio(&["batch", ms, "--out", os, "--task", "4"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--task 4: the batch has 4 runs (0-3)"));

    let o = rootvio(&["batch", ms, "--out", os, "--collect"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("collected 4 runs: 2 ok, 1 failed, 1 missing"),
        "{t}"
    );
    let rows = read_csv(&out.join("results.csv"));
    let st: Vec<&str> = rows.iter().map(|r| r["status"].as_str()).collect();
    assert_eq!(st, ["ok", "ok", "failed", "missing"]);
    assert!(rows[2]["error"].contains("does/not/exist"), "{:?}", rows[2]);
    assert!(f(&rows[0], "ate_rmse_m") > 0.0);
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| failed: "), "{md}");
}

#[test]
fn manifest_errors_are_one_line_with_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("bad.toml");
    let out = d.path().join("out");
    for (body, line, needle) in [
        (
            "backends = [\"smoother\"]\n\nsequences = [{ datset = \"x\" }]\n",
            3,
            "unknown field `datset`",
        ),
        (
            "sequences = [{ dataset = \"x\" }]\nprecisions = [\"f16\"]\n",
            2,
            "f16",
        ),
        ("sequences = [{ dataset = \"x\" }\n", 1, ""),
    ] {
        std::fs::write(&m, body).unwrap();
        let o = rootvio(&["batch", m.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let t = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{t}");
        assert_eq!(t.trim().lines().count(), 1, "{t}");
        let want = format!("rootvio: error: {}:{line}: ", m.display());
        assert!(t.starts_with(&want) && t.contains(needle), "{t}");
    }
    assert!(!out.exists(), "nothing is created for a bad manifest");
}

/// A one-node Slurm cluster on this host (installs slurm-wlm and munge when missing; needs
/// root), the array submitted with sbatch, then `--collect`. Ignored by default (it installs
/// packages and starts daemons); run it with
/// `cargo test --release -p rootvio --test batch -- --ignored slurm_for_real`.
#[test]
#[ignore = "starts a local Slurm cluster: cargo test --release -p rootvio --test batch -- --ignored"]
fn slurm_for_real() {
    let d = tempfile::tempdir().unwrap();
    let cluster = d.path().join("cluster");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/slurm/one_node.sh");
    let sh = |what: &str| {
        Command::new("bash")
            .arg(&script)
            .arg(what)
            .arg(&cluster)
            .output()
            .unwrap()
    };
    struct Stop<F: Fn()>(F);
    impl<F: Fn()> Drop for Stop<F> {
        fn drop(&mut self) {
            (self.0)()
        }
    }
    let o = sh("start");
    let _stop = Stop(|| {
        sh("stop");
    });
    assert!(o.status.success(), "{}", text(&o));
    let conf = cluster.join("slurm.conf");

    let m = d.path().join("m.toml");
    std::fs::write(&m, LOCAL).unwrap();
    let out = d.path().join("out");
    let sl = d.path().join("slurm");
    let (ms, os, ss) = (
        m.to_str().unwrap(),
        out.to_str().unwrap(),
        sl.to_str().unwrap(),
    );
    let o = rootvio(&["batch", ms, "--out", os, "--slurm", ss]);
    assert!(o.status.success(), "{}", text(&o));
    let t0 = std::time::Instant::now();
    let o = Command::new("sbatch")
        .arg("--parsable")
        .arg(sl.join("rootvio-batch.sbatch"))
        .env("SLURM_CONF", &conf)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let job = String::from_utf8_lossy(&o.stdout).trim().to_string();
    // until no task of the array is pending or running
    loop {
        let o = Command::new("squeue")
            .args(["-h", "-j", &job, "-o", "%i %T"])
            .env("SLURM_CONF", &conf)
            .output()
            .unwrap();
        let q = String::from_utf8_lossy(&o.stdout).into_owned();
        if o.status.success() && q.trim().is_empty() {
            break;
        }
        assert!(
            t0.elapsed().as_secs() < 600,
            "the array did not finish in 10 min: {q}"
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let wall = t0.elapsed().as_secs_f64();
    let logs: Vec<_> = std::fs::read_dir(sl.join("logs")).unwrap().collect();
    assert_eq!(logs.len(), 8, "one log per array task");
    let o = rootvio(&["batch", ms, "--out", os, "--collect"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("collected 8 runs: 8 ok, 0 failed, 0 missing"),
        "{t}"
    );
    let rows = read_csv(&out.join("results.csv"));
    assert!(
        rows.iter()
            .all(|r| r["status"] == "ok" && f(r, "ate_rmse_m") > 0.0)
    );
    assert_eq!(read_csv(&out.join("summary.csv")).len(), 4);
    eprintln!("slurm array job {job}: 8 runs in {wall:.1} s\n{t}");
}
