//! End-to-end tests of `rootvio run`: argument errors, `--print-config`, and runs on a
//! simulated measurement stream.

use rootvio::run_config::RunConfig;
use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{rootvio, simulate, stderr, stdout};

/// Exit code 2 and exactly one line `rootvio: error: …` containing `needle`.
fn assert_one_line_error(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr:\n{err}");
    let lines: Vec<&str> = err.trim().lines().collect();
    assert_eq!(lines.len(), 1, "expected one line, got:\n{err}");
    assert!(lines[0].starts_with("rootvio: error: "), "{err}");
    assert!(lines[0].contains(needle), "'{needle}' missing in: {err}");
}

#[test]
fn print_config_prints_toml_that_config_reads_back() {
    let o = rootvio(&["run", "--print-config"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert_eq!(
        RunConfig::from_toml(&text, "stdout").unwrap(),
        RunConfig::default()
    );

    let o = rootvio(&[
        "run",
        "--print-config",
        "--precision",
        "f32",
        "--opt",
        "sc",
        "--marg",
        "sc-ldlt",
        "--threads",
        "2",
        "--vo",
        "--align",
        "posyaw",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let c = RunConfig::from_toml(&text, "stdout").unwrap();
    assert_eq!(c.run.precision, geometry::Precision::F32);
    assert_eq!(c.smoother.opt, smoother::OptKind::Sc);
    assert_eq!(c.smoother.marg, smoother::MargKind::ScLdlt);
    assert_eq!(c.smoother.threads, 2);
    assert!(c.run.vo);

    // the printed file, read back with --config, prints the same again
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("run.toml");
    std::fs::write(&f, &text).unwrap();
    let o = rootvio(&["run", "--config", f.to_str().unwrap(), "--print-config"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o), text);
}

#[test]
fn config_errors_name_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("bad.toml");
    std::fs::write(&f, "[smoother]\nmax_kfs = 7\nmax_keyframes = 7\n").unwrap();
    let fs = f.to_str().unwrap();
    let o = rootvio(&["run", "--config", fs, "--print-config"]);
    assert_one_line_error(&o, &format!("{fs}:3: unknown field `max_keyframes`"));
    std::fs::write(&f, "[run]\nbackend = \"kalman\"\n").unwrap();
    assert_one_line_error(&rootvio(&["run", "--config", fs]), &format!("{fs}:2:"));
    let o = rootvio(&["run", "--config", "/nonexistent/rootvio.toml"]);
    assert_one_line_error(&o, "/nonexistent/rootvio.toml");
}

#[test]
fn argument_errors_exit_2() {
    for bad in [
        &["run", "--marg", "qr"][..],
        &["run", "--opt", "dense"],
        &["run", "--backend", "kalman"],
        &["run", "--align", "fancy"],
        &["run", "--init", "magic"],
        &["run", "--threads", "many"],
    ] {
        let o = rootvio(bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{bad:?}");
    }
    assert_one_line_error(
        &rootvio(&["run", "--dataset", "/nonexistent/f", "--backend", "filter"]),
        "/nonexistent/f",
    );
    assert_one_line_error(
        &rootvio(&["run", "--dataset", "/nonexistent/rootvio/ds"]),
        "/nonexistent/rootvio/ds",
    );
    assert_one_line_error(
        &rootvio(&["run", "--dataset", ".", "--threads", "0"]),
        "--threads",
    );
}

fn simulate_stream(dir: &Path) {
    simulate(dir, "stream", "8");
}

/// The whole path (open, ground truth, pipeline, back end) on a stream: whatever the back end
/// does, the command ends with success or with one error line, never a panic.
#[test]
fn run_on_a_stream_ends_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("stream");
    simulate_stream(&ds);
    let o = rootvio(&["run", "--dataset", ds.to_str().unwrap(), "--quiet"]);
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    if !o.status.success() {
        assert_one_line_error(&o, "");
    }
    // a stream without IMU needs --vo
    std::fs::remove_file(ds.join("imu0/data.csv")).unwrap();
    let o = rootvio(&["run", "--dataset", ds.to_str().unwrap(), "--quiet"]);
    assert_one_line_error(&o, "--vo");
}

/// The smoother end to end on an 8 s simulated stereo-VIO stream: trajectory, report keys and
/// accuracy.
#[test]
fn smoother_runs_a_simulated_stream() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("stream");
    simulate_stream(&ds);
    let (traj, report) = (d.path().join("est.tum"), d.path().join("r.json"));
    for precision in ["f64", "f32"] {
        let o = rootvio(&[
            "run",
            "--dataset",
            ds.to_str().unwrap(),
            "--format",
            "stream",
            "--precision",
            precision,
            "--out-traj",
            traj.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("ATE"), "{}", stdout(&o));
        let est = trajectory::read_tum(&traj).unwrap();
        assert!(est.len() > 60, "{} poses", est.len());
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        assert_eq!(v["backend"], "smoother");
        assert_eq!(v["precision"], precision);
        assert!(v["frames"].as_u64().unwrap() > 60);
        assert_eq!(v["ate"]["align"], "se3");
        let rmse = v["ate"]["rmse_m"].as_f64().unwrap();
        assert!(rmse < 0.05, "ATE {rmse} m");
        for k in ["mean", "median", "p95", "max"] {
            assert!(v["timing"]["backend_ms_per_frame"][k].is_number(), "{k}");
        }
        assert!(v["timing"]["stages"].is_object());
        assert!(v["real_time_factor"].as_f64().unwrap() > 0.0);
        assert!(v["gauge"].is_array() && v["outliers"].is_object());
        assert_eq!(v["config"]["run"]["precision"], precision);
    }
}

/// The filter's OpenVINS outputs round-trip through `rootvio eval`: the 20-column trajectory
/// and the TUM trajectory with the 6×6 covariance file give the report's NEES.
#[test]
fn filter_openvins_outputs_give_the_reports_nees() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("stream");
    simulate_stream(&ds);
    let p = |n: &str| d.path().join(n).to_str().unwrap().to_string();
    let run = |fmt: &str, traj: &str, extra: &[&str]| {
        let mut args = vec![
            "run",
            "--dataset",
            ds.to_str().unwrap(),
            "--format",
            "stream",
            "--backend",
            "filter",
            "--out-traj",
            traj,
            "--out-traj-format",
            fmt,
            "--quiet",
        ];
        args.extend_from_slice(extra);
        let o = rootvio(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    };
    let (ov, tum, cov, rep) = (p("est.txt"), p("est.tum"), p("cov.txt"), p("r.json"));
    let plots = p("plots");
    run("openvins", &ov, &["--report", &rep, "--plot", &plots]);
    // the run's plots: trajectory and errors against ground truth, the filter's condition
    // numbers and calibration convergence (one panel each), as PNG and SVG
    for f in ["trajectory", "errors", "filter"] {
        for ext in ["png", "svg"] {
            let f = d.path().join("plots").join(format!("{f}.{ext}"));
            assert!(
                std::fs::metadata(&f).unwrap().len() > 1000,
                "{}",
                f.display()
            );
        }
    }
    let svg = std::fs::read_to_string(d.path().join("plots/filter.svg")).unwrap();
    for title in [
        "Condition number of F",
        "Time offset",
        "Extrinsic translation",
    ] {
        assert!(svg.contains(title), "{title} missing in filter.svg");
    }
    run("tum", &tum, &["--out-cov", &cov]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rep).unwrap()).unwrap();
    assert_eq!(v["nees"]["align"], "none");
    let want = [
        v["nees"]["ori"].as_f64().unwrap(),
        v["nees"]["pos"].as_f64().unwrap(),
    ];
    let gt = ds.join("state_groundtruth_estimate0/data.csv");
    for (i, est) in [vec!["--est", &ov], vec!["--est", &tum, "--est-cov", &cov]]
        .into_iter()
        .enumerate()
    {
        let json = p(&format!("e{i}.json"));
        let mut args = vec!["eval", "--gt", gt.to_str().unwrap(), "--align", "none"];
        args.extend(est);
        args.extend(["--json", json.as_str()]);
        let o = rootvio(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let e: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let got = [
            e["nees"]["ori"].as_f64().unwrap(),
            e["nees"]["pos"].as_f64().unwrap(),
        ];
        // the report evaluates the estimates as written (read back), so `eval` on the
        // OpenVINS file gives its figures exactly; the TUM + 6×6 pair to rounding
        if i == 0 {
            assert_eq!(got, want, "eval NEES vs report");
        }
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g - w).abs() <= 1e-6 * w.abs(),
                "eval NEES {got:?} vs report {want:?}"
            );
        }
    }
    // the smoother has no pose covariance: --out-cov is one clear error
    let o = rootvio(&[
        "run",
        "--dataset",
        ds.to_str().unwrap(),
        "--format",
        "stream",
        "--out-cov",
        &cov,
        "--quiet",
    ]);
    assert_one_line_error(&o, "--out-cov");
}

/// Rendered stereo + IMU through the front end: the EuRoC layout with both back ends and the
/// ROS 2 MCAP recording of the same kind of flight, initialized from the data (the built-in
/// flight starts at rest), with the report's front-end section and initialization event.
#[test]
fn runs_on_rendered_images_euroc_and_mcap() {
    let d = tempfile::tempdir().unwrap();
    for (format, secs) in [("euroc", "4"), ("mcap", "3")] {
        let ds = d.path().join(format);
        simulate(&ds, format, secs);
        let backends: &[(&str, &str)] = if format == "euroc" {
            &[("smoother", "f32"), ("filter", "f64")]
        } else {
            &[("smoother", "f64")]
        };
        for (backend, precision) in backends {
            let report = d.path().join(format!("{format}-{backend}.json"));
            let traj = d.path().join(format!("{format}-{backend}.tum"));
            let o = rootvio(&[
                "run",
                "--dataset",
                ds.to_str().unwrap(),
                "--backend",
                backend,
                "--precision",
                precision,
                "--init",
                "data",
                "--report",
                report.to_str().unwrap(),
                "--out-traj",
                traj.to_str().unwrap(),
                "--quiet",
            ]);
            assert!(o.status.success(), "{format} {backend}: {}", stderr(&o));
            let out = stdout(&o);
            assert!(out.contains("init: static initialization"), "{out}");
            assert!(out.contains("front end:"), "{out}");
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
            let rmse = v["ate"]["rmse_m"].as_f64().unwrap();
            assert!(rmse < 0.02, "{format} {backend}: ATE {rmse} m");
            let fe = &v["front_end"];
            assert!(fe["tracks_alive_mean"].as_f64().unwrap() > 100.0, "{fe}");
            assert!(fe["secondary_obs_mean"].as_f64().unwrap() > 50.0, "{fe}");
            assert!(v["timing"]["frontend_ms_per_frame"]["median"].is_number());
            let frames = v["frames"].as_u64().unwrap();
            assert!(frames >= 55, "{frames} frames");
            let est = trajectory::read_tum(&traj).unwrap();
            assert!(est.len() as u64 + 12 >= frames, "{} estimates", est.len());
        }
    }
}

/// Determinism (issue 16 item 4), end to end on rendered images: the front end's rayon pool
/// and the back end's workers at 1 and at 2 threads, and a repeated 2-thread run, give
/// byte-identical trajectories and covariances, with both back ends (the filter with
/// covariances, in the OpenVINS format).
#[test]
fn runs_are_bit_identical_across_thread_counts_and_repeats() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("euroc");
    simulate(&ds, "euroc", "4");
    for backend in ["smoother", "filter"] {
        let run = |threads: &str, tag: &str| {
            let traj = d.path().join(format!("{backend}-{tag}.txt"));
            let o = Command::new(env!("CARGO_BIN_EXE_rootvio"))
                .env("RAYON_NUM_THREADS", threads)
                .args([
                    "run",
                    "--dataset",
                    ds.to_str().unwrap(),
                    "--backend",
                    backend,
                    "--precision",
                    "f32",
                    "--threads",
                    threads,
                    "--init",
                    "data",
                    "--out-traj",
                    traj.to_str().unwrap(),
                    "--out-traj-format",
                    "openvins",
                    "--quiet",
                ])
                .output()
                .expect("spawn rootvio");
            assert!(o.status.success(), "{backend} {tag}: {}", stderr(&o));
            std::fs::read(&traj).unwrap()
        };
        let one = run("1", "t1");
        let two = run("2", "t2");
        let again = run("2", "t2-again");
        assert!(
            String::from_utf8_lossy(&one).lines().count() > 50,
            "{backend}: too few estimates"
        );
        assert!(one == two, "{backend}: 1 and 2 threads differ");
        assert!(two == again, "{backend}: two 2-thread runs differ");
    }
}

/// SIGINT mid-run: the run stops, still writes the trajectory, the report (marked partial) and
/// the Foxglove recording (through temporary files renamed into place) and exits with 130.
#[test]
fn sigint_writes_partial_outputs() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("long");
    simulate(&ds, "stream", "300");
    let (traj, report) = (d.path().join("est.tum"), d.path().join("r.json"));
    let rec = d.path().join("run.mcap");
    let child = Command::new(env!("CARGO_BIN_EXE_rootvio"))
        .args([
            "run",
            "--dataset",
            ds.to_str().unwrap(),
            "--threads",
            "1",
            "--out-traj",
            traj.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
            "--mcap-out",
            rec.to_str().unwrap(),
            "--quiet",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // 3000 frames take ~10 s; interrupt after 1.5 s
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let kill = Command::new("sh")
        .args(["-c", &format!("kill -INT {}", child.id())])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stderr(&o).contains("interrupted"), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(v["partial"], true);
    assert!(v["stopped"].as_str().unwrap().contains("interrupted"));
    let frames = v["frames"].as_u64().unwrap();
    assert!(frames > 0 && frames < 3000, "{frames} frames");
    let est = trajectory::read_tum(&traj).unwrap();
    assert_eq!(est.len() as u64, v["estimates"].as_u64().unwrap());
    // the estimates streamed into temporary files, all renamed or removed
    let left: Vec<String> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
    // the recording holds one pose per estimate
    let buf = std::fs::read(&rec).unwrap();
    let s = mcap::Summary::read(&buf).unwrap().unwrap();
    let id = s
        .channels
        .values()
        .find(|c| c.topic == "/estimate/pose")
        .unwrap()
        .id;
    let poses = s.stats.unwrap().channel_message_counts[&id];
    assert_eq!(poses, est.len() as u64);
    // no temporary file is left behind
    let left: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Dynamic initialization end to end: a stream and a rendered EuRoC sequence along real EuRoC
/// motion (V1_02_medium from 20 s on, the MAV already flying), `--init data` on both back
/// ends: the report says it initialized dynamically within the first 1.5 s, and the ATE stays
/// within twice (+ 5 mm) that of the run started from the ground truth.
#[test]
fn dynamic_initialization_on_a_moving_start() {
    let Some(src) = shared_data::path("trajectories/euroc_V1_02_medium_gt.tum") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    // the poses from 20 s (50 Hz rows 1000..1700): moving at the first frame
    let text = std::fs::read_to_string(&src).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    let traj_in = d.path().join("v102_moving.tum");
    std::fs::write(&traj_in, rows[1000..1700].join("\n") + "\n").unwrap();
    for (format, secs) in [("stream", "12"), ("euroc", "3")] {
        let ds = d.path().join(format);
        let o = rootvio(&[
            "simulate",
            "--trajectory",
            traj_in.to_str().unwrap(),
            "--out",
            ds.to_str().unwrap(),
            "--format",
            format,
            "--duration",
            secs,
            "--quiet",
        ]);
        assert!(o.status.success(), "simulate {format}: {}", stderr(&o));
        for backend in ["smoother", "filter"] {
            let mut ate = Vec::new();
            for init in ["data", "gt"] {
                let report = d.path().join(format!("{format}-{backend}-{init}.json"));
                let o = rootvio(&[
                    "run",
                    "--dataset",
                    ds.to_str().unwrap(),
                    "--backend",
                    backend,
                    "--init",
                    init,
                    "--report",
                    report.to_str().unwrap(),
                    "--quiet",
                ]);
                assert!(
                    o.status.success(),
                    "{format} {backend} {init}: {}",
                    stderr(&o)
                );
                let out = stdout(&o);
                let v: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
                ate.push(v["ate"]["rmse_m"].as_f64().unwrap());
                if init == "data" {
                    assert!(out.contains("init: dynamic initialization"), "{out}");
                    // "(0.90 s after the first frame)"
                    let after: f64 = out
                        .split("init: dynamic initialization at ")
                        .nth(1)
                        .and_then(|s| s.split(" s after").next())
                        .and_then(|s| s.rsplit('(').next())
                        .and_then(|s| s.parse().ok())
                        .unwrap_or_else(|| panic!("{out}"));
                    assert!(after <= 1.5, "{format} {backend}: {after} s\n{out}");
                }
            }
            eprintln!(
                "{format} {backend}: ATE data {:.4} m, gt {:.4} m",
                ate[0], ate[1]
            );
            assert!(
                ate[0] <= 2.0 * ate[1] + 0.005,
                "{format} {backend}: ATE data {} m vs gt {} m",
                ate[0],
                ate[1]
            );
        }
    }
}
