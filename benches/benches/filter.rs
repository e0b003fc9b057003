//! The filter back end per frame (issue 13 item 9): SRF-PQR, SRF-LLT, EKF and SRIF × f32/f64,
//! one thread, on the shared `udel_gore_mono` and `udel_gore_stereo` streams (or a simulated
//! 60 s stream when `../shared` is absent), with the stage breakdown and the ratio to
//! OpenVINS's time on the same measurements. Times are medians over the frames of one run
//! (the machine is shared: run it twice and quote the medians).
//!
//! `cargo bench -p rootvio-benches --bench filter` (build flags as set in RUSTFLAGS; OpenVINS's
//! figures are without `-march=native`, as is the default build here).
//! `FILTER_BENCH_FRAMES=N` limits the frames per run (default: all).

use backend::{Backend, GroundTruth};
use filter::{Filter, FilterConfig, UpdateKind};
use std::path::{Path, PathBuf};

struct Row {
    name: String,
    ate_m: f64,
    median_ms: f64,
    mean_ms: f64,
    p95_ms: f64,
    stages: Vec<(String, f64)>,
}

const STAGES: [&str; 7] = [
    "propagation",
    "msckf",
    "chi2",
    "slam_update",
    "slam_init",
    "update",
    "marginalization",
];

fn run<S: sqrt::SqrtScalar>(dir: &Path, kind: UpdateKind, max_frames: usize) -> Row {
    let (ds, rig, rows, gt) = rootvio_benches::stream_truth(dir);
    let cfg = FilterConfig {
        update: kind,
        ..FilterConfig::default()
    };
    let mut f = Filter::<S>::new(cfg, &rig, Some(GroundTruth::new(rows))).unwrap();
    let (out, ate_m) = rootvio_benches::run_stream(&mut f, &ds, &rig, &gt, max_frames);
    let frames = out.frame_ms.len() as f64;
    let st = out.frame_ms.stats();
    let d = f.diagnostics();
    let per = |k: &str| d.stages.get(k).map(|s| s.total_ms / frames).unwrap_or(0.0);
    Row {
        name: format!("{} {}", kind.label(), S::NAME),
        ate_m,
        median_ms: st.median,
        mean_ms: st.mean,
        p95_ms: st.p95,
        stages: STAGES.iter().map(|k| (k.to_string(), per(k))).collect(),
    }
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/streams");
    let max_frames: usize = std::env::var("FILTER_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    let mut streams: Vec<(String, PathBuf, Option<f64>)> = Vec::new();
    let _tmp;
    if root.is_dir() {
        // OpenVINS's median ms/frame on the same measurements (openvins/summary.txt)
        streams.push((
            "udel_gore_mono".into(),
            root.join("udel_gore_mono"),
            Some(5.12),
        ));
        streams.push((
            "udel_gore_stereo".into(),
            root.join("udel_gore_stereo"),
            Some(10.66),
        ));
    } else {
        let t = std::env::temp_dir().join(format!("rootvio-filter-bench-{}", std::process::id()));
        std::fs::create_dir_all(&t).unwrap();
        let mut cfg = sim::SimConfig::new(sim::OutputFormat::Stream);
        cfg.duration_s = Some(60.0);
        sim::simulate(&cfg, &t, &|_, _| {}).expect("simulate");
        _tmp = t.clone();
        streams.push(("simulated 60 s".into(), t, None));
    }
    println!(
        "frames per run: {}, RUSTFLAGS={:?}, one thread",
        if max_frames == usize::MAX {
            "all".to_string()
        } else {
            max_frames.to_string()
        },
        option_env!("RUSTFLAGS").unwrap_or("")
    );
    for (name, dir, ov) in &streams {
        let mut rows = Vec::new();
        for kind in [
            UpdateKind::Pqr,
            UpdateKind::Llt,
            UpdateKind::Ekf,
            UpdateKind::Srif,
        ] {
            for prec in ["f32", "f64"] {
                let r = if prec == "f32" {
                    run::<f32>(dir, kind, max_frames)
                } else {
                    run::<f64>(dir, kind, max_frames)
                };
                eprintln!("  done {name} {}", r.name);
                rows.push(r);
            }
        }
        println!("\n{name}:");
        print!("| update precision | ATE SE3 m | ms/frame median | mean | p95 | vs OpenVINS |");
        for s in STAGES {
            print!(" {s} |");
        }
        println!("\n|---|---|---|---|---|---|{}", "---|".repeat(STAGES.len()));
        for r in &rows {
            let ratio = ov.map_or("-".to_string(), |o| format!("{:.2}×", r.median_ms / o));
            print!(
                "| {} | {:.4} | {:.3} | {:.3} | {:.3} | {ratio} |",
                r.name, r.ate_m, r.median_ms, r.mean_ms, r.p95_ms
            );
            for (_, v) in &r.stages {
                print!(" {v:.3} |");
            }
            println!();
        }
        let find = |n: &str| rows.iter().find(|r| r.name == n);
        if let (Some(a), Some(b)) = (find("srf-pqr f32"), find("ekf f64")) {
            println!("SRF-PQR f32 / EKF f64: {:.2}", a.median_ms / b.median_ms);
        }
        if let (Some(a), Some(b)) = (find("srf-pqr f32"), find("srf-pqr f64")) {
            println!("SRF-PQR f64 / f32: {:.2}", b.median_ms / a.median_ms);
        }
        if let (Some(a), Some(b)) = (find("srf-pqr f32"), find("srf-llt f32")) {
            println!("SRF-LLT / SRF-PQR (f32): {:.2}", b.median_ms / a.median_ms);
        }
    }
}
