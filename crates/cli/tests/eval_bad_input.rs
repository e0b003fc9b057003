//! `rootvio eval` on bad input: KITTI without times, endless lines, figures that cannot be
//! computed, RPE deltas beyond the sequence. Each is one `rootvio: error:` line and exit 2
//! (or a warning line for a partly usable request).

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

mod common;
use common::{rootvio, stderr};

/// Asserts exit code 2 and a single `rootvio: error:` line; returns it.
#[track_caller]
fn one_line_error(o: &Output) -> String {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    assert!(e.starts_with("rootvio: error: "), "{e}");
    e
}

/// KITTI pose lines of a helix, and their times (0.1 s apart, from 100 s).
fn kitti(n: usize) -> (String, String) {
    let (mut poses, mut times) = (String::new(), String::new());
    for k in 0..n {
        let a = k as f64 * 0.2;
        let (c, s) = (a.cos(), a.sin());
        poses += &format!(
            "{c:e} {:e} 0 {:e} {s:e} {c:e} 0 {:e} 0 0 1 {:e}\n",
            -s,
            3.0 * c,
            3.0 * s,
            0.5 * k as f64
        );
        times += &format!("{}.{}\n", 100 + k / 10, k % 10);
    }
    (poses, times)
}

fn tum(n: usize, x_of: impl Fn(usize) -> f64) -> String {
    let mut t = String::new();
    for k in 0..n {
        let a = k as f64 * 0.3;
        t += &format!(
            "{}.5 {:e} {} {} 0 0 0 1\n",
            k,
            x_of(k),
            a.sin(),
            0.1 * k as f64
        );
    }
    t
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn kitti_needs_its_times_file_or_an_explicit_rate() {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(d.path().join("poses")).unwrap();
    std::fs::create_dir_all(d.path().join("sequences/03")).unwrap();
    let p = d.path().join("poses/03.txt");
    let t = d.path().join("sequences/03/times.txt");
    let (poses, times) = kitti(30);
    std::fs::write(&p, poses).unwrap();
    std::fs::write(&t, times).unwrap();
    let tumf = d.path().join("est.tum");
    // the same poses as TUM, stamped as the times file
    {
        let tr = trajectory::read_kitti(&p, Some(&t)).unwrap();
        trajectory::write_tum(&tumf, &tr).unwrap();
    }
    // found beside (`../sequences/03/times.txt`): the KITTI file against its TUM copy
    let o = rootvio(&["eval", "--gt", s(&p), "--est", s(&tumf), "--align", "se3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("30 poses"), "{out}");

    // without a times file: refused, saying how to pass one
    std::fs::remove_file(&t).unwrap();
    let e = one_line_error(&rootvio(&["eval", "--gt", s(&p), "--est", s(&p)]));
    assert!(
        e.contains("03.txt: KITTI poses carry no time stamps"),
        "{e}"
    );
    assert!(e.contains("sequences/03/times.txt"), "{e}");
    assert!(e.contains("--gt-times FILE"), "{e}");
    assert!(e.contains("--kitti-rate HZ"), "{e}");
    // explicitly passed, or a fixed rate asked for
    let t2 = d.path().join("t2.txt");
    std::fs::write(&t2, kitti(30).1).unwrap();
    let o = rootvio(&[
        "eval",
        "--gt",
        s(&p),
        "--gt-times",
        s(&t2),
        "--est",
        s(&tumf),
        "--align",
        "se3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = rootvio(&[
        "eval",
        "--gt",
        s(&p),
        "--est",
        s(&p),
        "--kitti-rate",
        "10",
        "--align",
        "se3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = one_line_error(&rootvio(&[
        "eval",
        "--gt",
        s(&p),
        "--est",
        s(&p),
        "--kitti-rate",
        "0",
    ]));
    assert!(e.contains("--kitti-rate"), "{e}");
}

#[test]
fn endless_lines_are_refused_quickly() {
    let d = tempfile::tempdir().unwrap();
    let gt = d.path().join("gt.tum");
    std::fs::write(&gt, tum(20, |k| (k as f64 * 0.3).cos())).unwrap();
    let long = d.path().join("long.tum");
    std::fs::write(&long, "1".repeat(200_000)).unwrap();
    let e = one_line_error(&rootvio(&["eval", "--gt", s(&long), "--est", s(&gt)]));
    assert!(
        e.contains("long.tum:1: line longer than 65536 bytes"),
        "{e}"
    );
    if Path::new("/dev/zero").exists() {
        let t0 = Instant::now();
        let e = one_line_error(&rootvio(&["eval", "--gt", "/dev/zero", "--est", s(&gt)]));
        assert!(
            e.contains("/dev/zero:1: line longer than 65536 bytes"),
            "{e}"
        );
        assert!(t0.elapsed() < Duration::from_secs(10));
    }
}

#[test]
fn figures_that_cannot_be_computed_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let gt = d.path().join("gt.tum");
    std::fs::write(&gt, tum(20, |k| (k as f64 * 0.3).cos())).unwrap();
    // an estimate at 1e300
    let far = d.path().join("far.tum");
    std::fs::write(&far, tum(20, |k| if k < 5 { 1.0 } else { 1e300 })).unwrap();
    let e = one_line_error(&rootvio(&[
        "eval",
        "--gt",
        s(&gt),
        "--est",
        s(&far),
        "--align",
        "none",
    ]));
    assert!(e.contains("not finite"), "{e}");

    // all-zero covariances
    let est = d.path().join("est.tum");
    std::fs::write(&est, tum(20, |k| (k as f64 * 0.3).cos())).unwrap();
    let cov = d.path().join("cov.txt");
    let c: String = (0..20)
        .map(|k| format!("{k}.5{}\n", " 0".repeat(21)))
        .collect();
    std::fs::write(&cov, c).unwrap();
    let e = one_line_error(&rootvio(&[
        "eval",
        "--gt",
        s(&gt),
        "--est",
        s(&est),
        "--est-cov",
        s(&cov),
    ]));
    assert!(e.contains("NEES cannot be computed"), "{e}");
    assert!(e.contains("positive definite"), "{e}");
}

#[test]
fn rpe_deltas_beyond_the_sequence_warn_or_fail() {
    let d = tempfile::tempdir().unwrap();
    let gt = d.path().join("gt.tum");
    std::fs::write(&gt, tum(20, |k| (k as f64 * 0.3).cos())).unwrap();
    let o = rootvio(&[
        "eval",
        "--gt",
        s(&gt),
        "--est",
        s(&gt),
        "--rpe-deltas",
        "1,25",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("rootvio: warning: RPE frame delta 25 is beyond the sequence of 20"),
        "{e}"
    );
    let e = one_line_error(&rootvio(&[
        "eval",
        "--gt",
        s(&gt),
        "--est",
        s(&gt),
        "--rpe-deltas",
        "25,40",
    ]));
    assert!(
        e.contains("RPE frame deltas 25,40 are all beyond the sequence of 20"),
        "{e}"
    );
}
