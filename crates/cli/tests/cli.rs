//! End-to-end tests of the `rootvio` binary: help, exit codes, one-line errors.

use std::process::Command;

mod common;
use common::rootvio;

#[test]
fn help_lists_every_subcommand() {
    let out = rootvio(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for sub in ["run", "simulate", "eval", "info", "batch"] {
        assert!(text.contains(sub), "help misses '{sub}':\n{text}");
        let sub_help = rootvio(&[sub, "--help"]);
        assert!(sub_help.status.success(), "{sub} --help failed");
    }
}

/// Choices are the libraries' own names: listed in --help, parsed by their `FromStr`, and an
/// unknown one is refused with the list.
#[test]
fn choices_are_listed_and_parsed_by_the_library() {
    let help = String::from_utf8_lossy(&rootvio(&["simulate", "--help"]).stdout).into_owned();
    for v in [
        "euroc|kitti|stream|mcap",
        "auto|room|street",
        "auto|body|kitti-camera",
    ] {
        assert!(help.contains(v), "simulate --help lacks {v}");
    }
    let help = String::from_utf8_lossy(&rootvio(&["run", "--help"]).stdout).into_owned();
    assert!(help.contains("auto|euroc|kitti|mcap|stream"));
    let o = rootvio(&["simulate", "--out", "/nonexistent/x", "--format", "bag"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("unknown output format 'bag'") && e.contains("mcap"),
        "{e}"
    );
    let o = rootvio(&["info", "/nonexistent/x", "--format", "rosbag"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("unknown dataset format 'rosbag'"), "{e}");
}

#[test]
fn unknown_subcommand_and_bad_flag_exit_2() {
    assert_eq!(rootvio(&["fly"]).status.code(), Some(2));
    assert_eq!(
        rootvio(&["run", "--precision", "f16"]).status.code(),
        Some(2)
    );
    let out = rootvio(&["run", "--precision", "f16"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("f16"));
}

#[test]
fn missing_dataset_is_one_line_and_exit_2() {
    let out = rootvio(&["info", "/nonexistent/rootvio/dataset"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        err.trim().lines().count(),
        1,
        "expected one line, got:\n{err}"
    );
    assert!(err.contains("/nonexistent/rootvio/dataset"), "{err}");
}

#[test]
fn simulate_mcap_then_info() {
    let d = tempfile::tempdir().unwrap();
    let bag = d.path().join("bag");
    let bag_s = bag.to_str().unwrap();
    let o = rootvio(&[
        "simulate",
        "--format",
        "mcap",
        "--out",
        bag_s,
        "--duration",
        "0.5",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let file = bag.join("bag_0.mcap");
    assert!(file.is_file() && bag.join("metadata.yaml").is_file());
    // the rosbag2 folder and the .mcap itself: calibration and ground truth found beside it
    for p in [bag_s, file.to_str().unwrap()] {
        let o = rootvio(&["info", p]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&o.stderr)
        );
        for needle in [
            "format:       ROS 2 MCAP",
            "frames:       11 synchronized, 2 camera(s), 20.00 Hz",
            "/cam0/image_raw 11 frames, 20.00 Hz, 752x480",
            "/cam1/image_raw 11 frames",
            "imu:          /imu0 (101 samples, 200.00 Hz)",
            "calibration:  2 camera(s)",
            "kalibr_imucam_chain.yaml",
            "state_groundtruth_estimate0/data.csv",
            "sensor_msgs/msg/Image (ros2msg / cdr) 11 messages",
            "sensor_msgs/msg/Imu (ros2msg / cdr) 101 messages",
            "check:        OK, no problems found",
        ] {
            assert!(text.contains(needle), "'{needle}' missing in:\n{text}");
        }
    }
}

/// `simulate --out`: a file or a non-empty folder is refused with one line (no stale files of an
/// earlier run beside the new ones); `--overwrite` replaces the folder's contents; a duration
/// out of range says so.
#[test]
fn simulate_out_must_be_new_or_empty_unless_overwrite() {
    let d = tempfile::tempdir().unwrap();
    let err = |o: &std::process::Output| {
        assert_eq!(o.status.code(), Some(2));
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(e.trim().lines().count(), 1, "{e}");
        e
    };
    let sim = |out: &std::path::Path, extra: &[&str]| {
        let mut a = vec![
            "simulate",
            "--out",
            out.to_str().unwrap(),
            "--format",
            "stream",
            "--duration",
            "1",
            "--quiet",
        ];
        a.extend_from_slice(extra);
        rootvio(&a)
    };
    let file = d.path().join("afile");
    std::fs::write(&file, "x").unwrap();
    assert!(err(&sim(&file, &[])).contains("exists and is not a folder"));
    // an empty folder is fine
    let out = d.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    assert!(sim(&out, &[]).status.success());
    std::fs::write(out.join("stale.txt"), "from an earlier run").unwrap();
    assert!(err(&sim(&out, &[])).contains("--overwrite"));
    assert!(
        out.join("stale.txt").exists(),
        "a refused run touches nothing"
    );
    assert!(sim(&out, &["--overwrite"]).status.success());
    assert!(!out.join("stale.txt").exists());
    assert!(out.join("imu0/data.csv").is_file());
    let long = d.path().join("long");
    let e = err(&rootvio(&[
        "simulate",
        "--out",
        long.to_str().unwrap(),
        "--format",
        "stream",
        "--duration",
        "1e9",
    ]));
    assert!(
        e.contains("below 1e6 s") && !e.contains("not positive"),
        "{e}"
    );
}

/// `info --calib FILE` without a dataset prints the calibration as a run reads it (every shipped
/// model), and a broken file is one error line with exit 2.
#[test]
fn info_prints_a_calibration_file_alone() {
    let ds = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets");
    for (file, want) in [
        ("euroc/kalibr_imucam_chain.yaml", "pinhole-radtan 752x480"),
        ("euroc/basalt_ds_calib.json", "ds 752x480"),
        ("tumvi/kalibr_imucam_chain.yaml", "kb4 512x512"),
        ("tumvi/basalt_eucm_calib.json", "eucm 512x512"),
    ] {
        let p = ds.join(file);
        let o = rootvio(&["info", "--calib", p.to_str().unwrap()]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            out.starts_with("calibration:  2 camera(s)") && out.contains(want),
            "{file}:\n{out}"
        );
        assert!(out.contains("  imu         gyro noise"), "{file}:\n{out}");
    }
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("bad.yaml");
    std::fs::write(&bad, "cam0:\n  camera_model: [\n").unwrap();
    let o = rootvio(&["info", "--calib", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.yaml:"), "{err}");
}

/// `rootvio run … | head`: a closed stdout neither panics nor stops the run, whose files are
/// written in full.
#[test]
fn closed_stdout_does_not_panic_or_lose_the_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let out = rootvio(&[
        "simulate",
        "--format",
        "stream",
        "--duration",
        "3",
        "--quiet",
        "--out",
        seq.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let traj = dir.path().join("t.txt");
    let report = dir.path().join("r.json");
    // a pipe whose reading end is gone before the child writes: every write fails (EPIPE)
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_rootvio"))
        .args([
            "run",
            "--dataset",
            seq.to_str().unwrap(),
            "--out-traj",
            traj.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
        ])
        .stdout(writer)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {err}", out.status.code());
    assert!(!err.contains("panicked"), "{err}");
    let lines = std::fs::read_to_string(&traj).unwrap().lines().count();
    assert!(lines > 20, "{lines} trajectory lines");
    assert!(
        std::fs::read_to_string(&report)
            .unwrap()
            .contains("\"ate\"")
    );
}
