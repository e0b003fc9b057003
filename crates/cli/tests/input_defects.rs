//! Sizes and calibrations from input (issue 16 item 7): bounded before anything is allocated,
//! Basalt JSON told by its content; each refusal is one line `rootvio: error: …`, exit code 2.

use std::path::Path;
use std::process::Output;

mod common;
use common::{rootvio, stderr};

/// Exit code 2 and exactly one line `rootvio: error: …` containing every needle.
fn assert_one_line_error(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr:\n{err}");
    let lines: Vec<&str> = err.trim().lines().collect();
    assert_eq!(lines.len(), 1, "expected one line, got:\n{err}");
    assert!(lines[0].starts_with("rootvio: error: "), "{err}");
    for n in needles {
        assert!(lines[0].contains(n), "'{n}' missing in: {err}");
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A short feature-stream simulation with `extra` flags into `out`.
fn simulate(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "simulate",
        "--format",
        "stream",
        "--duration",
        "1",
        "--quiet",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    rootvio(&args)
}

#[test]
fn simulate_bounds_sizes_from_input() {
    let d = tempfile::tempdir().unwrap();
    let o = simulate(&d.path().join("a"), &["--max-features", "4000000000"]);
    assert_one_line_error(&o, &["--max-features 4000000000 must be at most 10000"]);
    let o = simulate(&d.path().join("b"), &["--max-features", "0"]);
    assert_one_line_error(&o, &["--max-features must be at least 1"]);
    // a calibration resolution of 100000 x 100000 px: refused at load time, naming the file
    let Some(calib) = shared_data::path("calib/openvins_euroc_mav") else {
        return;
    };
    let text = std::fs::read_to_string(calib.join("kalibr_imucam_chain.yaml")).unwrap();
    assert!(text.contains("resolution: [752, 480]"), "{text}");
    let chain = d.path().join("chain.yaml");
    std::fs::write(&chain, text.replace("[752, 480]", "[100000, 100000]")).unwrap();
    let o = rootvio(&[
        "simulate",
        "--format",
        "euroc",
        "--duration",
        "1",
        "--quiet",
        "--out",
        s(&d.path().join("c")),
        "--calib",
        s(&chain),
    ]);
    assert_one_line_error(&o, &[s(&chain), "cam0.resolution", "at most 16384"]);
}

#[test]
fn basalt_json_calibration_is_told_by_its_content() {
    let Some(json) = shared_data::path("calib/basalt/euroc_ds_calib.json") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let named_yaml = d.path().join("calib.yaml");
    std::fs::copy(&json, &named_yaml).unwrap();
    // simulate takes Basalt JSON, by name or by content
    for (k, calib) in [&json, &named_yaml].into_iter().enumerate() {
        let out = d.path().join(format!("sim{k}"));
        let o = simulate(&out, &["--calib", s(calib)]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    // --calib-imu goes with a Kalibr camchain only
    let imu = json.with_file_name("../openvins_euroc_mav/kalibr_imu_chain.yaml");
    let o = simulate(
        &d.path().join("x"),
        &["--calib", s(&named_yaml), "--calib-imu", s(&imu)],
    );
    assert_one_line_error(&o, &["calib.yaml is Basalt JSON"]);
    // run and info load it as well
    let o = rootvio(&["info", s(&d.path().join("sim1")), "--calib", s(&named_yaml)]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("calibration:  2 camera(s)"), "{out}");
}
