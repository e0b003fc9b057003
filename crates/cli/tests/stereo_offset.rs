//! Stereo VO's disparity-offset self-calibration (`--stereo-offset auto`, the default): it
//! finds an offset put into an exact rendered calibration, keeps an exact one, and brings the
//! real KITTI excerpt, whose stock calibration has one, within 2 % of the distance.

use std::path::Path;

mod common;
use common::{copy_dir, ok, rootvio, simulate};

/// `rootvio run --vo` on `ds`: the report.
fn vo(ds: &Path, report: &Path, mode: &str) -> serde_json::Value {
    let o = rootvio(&[
        "run",
        "--vo",
        "--dataset",
        ds.to_str().unwrap(),
        "--stereo-offset",
        mode,
        "--report",
        report.to_str().unwrap(),
        "--quiet",
    ]);
    ok(&o, &format!("run {}", ds.display()));
    serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap()
}

/// The report's stereo-offset event, if any.
fn offset_event(r: &serde_json::Value) -> Option<String> {
    r["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|e| e.as_str())
        .find(|e| e.starts_with("stereo offset"))
        .map(str::to_string)
}

/// The offsets each pass estimated, px, and the second camera's cx before and after.
fn passes(event: &str) -> (Vec<f64>, f64, f64) {
    let offsets = event
        .split("stereo offset: ")
        .skip(1)
        .map(|s| s.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    let all = event.rsplit("cam1 cx ").next().unwrap();
    let v: Vec<f64> = all
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    (offsets, v[0], v[1])
}

fn ate(r: &serde_json::Value) -> f64 {
    r["ate"]["rmse_m"].as_f64().unwrap()
}

#[test]
fn an_offset_put_into_a_rendered_calibration_is_found_and_an_exact_one_kept() {
    let d = tempfile::tempdir().unwrap();
    let exact = d.path().join("exact");
    simulate(&exact, "kitti", "10");
    // the same drive with cam1's principal point 1.2 px off in its calibration
    let off = d.path().join("off");
    copy_dir(&exact, &off);
    let seq = Path::new("sequences/00");
    let calib = std::fs::read_to_string(exact.join(seq).join("calib.txt")).unwrap();
    let cx1: f64 = calib
        .lines()
        .nth(1)
        .unwrap()
        .split_whitespace()
        .nth(3)
        .unwrap()
        .parse()
        .unwrap();
    let moved: Vec<String> = calib
        .lines()
        .map(|l| match l.strip_prefix("P1: ") {
            Some(rest) => {
                let mut v: Vec<f64> = rest
                    .split_whitespace()
                    .map(|s| s.parse().unwrap())
                    .collect();
                v[2] += 1.2;
                format!(
                    "P1: {}",
                    v.iter()
                        .map(|x| format!("{x:e}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                )
            }
            None => l.to_string(),
        })
        .collect();
    std::fs::write(off.join(seq).join("calib.txt"), moved.join("\n") + "\n").unwrap();

    let r_exact = vo(&exact, &d.path().join("exact.json"), "auto");
    let e = offset_event(&r_exact).expect("a rectified pair is calibrated");
    let (o_exact, _, after) = passes(&e);
    assert_eq!(o_exact.len(), 1, "{e}");
    assert!(o_exact[0].abs() < 0.2 && (after - cx1).abs() < 0.01, "{e}");

    let r_kept = vo(&off, &d.path().join("kept.json"), "off");
    assert!(offset_event(&r_kept).is_none());
    let r_found = vo(&off, &d.path().join("found.json"), "auto");
    let e = offset_event(&r_found).unwrap();
    let (o, before, after) = passes(&e);
    // the calibration puts cam1's principal point 1.2 px right of the images': disparities
    // read 1.2 px large against it, and the principal point goes back
    assert!((o[0] - 1.2).abs() < 0.2, "{e}");
    assert!(
        (before - cx1 - 1.2).abs() < 0.01 && (after - cx1).abs() < 0.15,
        "{e}"
    );
    assert!(
        ate(&r_found) < 0.5 * ate(&r_kept) && ate(&r_found) < 1.5 * ate(&r_exact) + 0.02,
        "ATE exact {} / offset kept {} / found {}",
        ate(&r_exact),
        ate(&r_kept),
        ate(&r_found)
    );
}

/// The real excerpt (51 frames, 51.8 m on a highway): the stock calibration's offset is found
/// (≈ −1 px: cam1's principal point moves right) and the ATE drops within 2 % of the distance.
#[test]
fn the_real_kitti_excerpt_is_within_two_percent() {
    let Some(ds) = shared_data::path("kitti_01_frames_000000-000050") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let auto = vo(&ds, &d.path().join("auto.json"), "auto");
    let stock = vo(&ds, &d.path().join("stock.json"), "off");
    let len = auto["rpe"]["path_length_m"].as_f64().unwrap();
    let e = offset_event(&auto).unwrap();
    let (_, before, after) = passes(&e);
    assert!(after - before > 0.5 && after - before < 1.6, "{e}");
    assert!(
        ate(&auto) <= 0.02 * len,
        "ATE {} over {len} m; {e}",
        ate(&auto)
    );
    assert!(
        ate(&auto) < 0.6 * ate(&stock),
        "{} vs stock {}",
        ate(&auto),
        ate(&stock)
    );
}
