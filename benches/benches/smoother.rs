//! The smoother back end per frame (issue 12 item 12): every cell of seed 001 Table 4
//! (opt ns|sc × marg sqrt|sc × f32|f64), one and two threads, on the shared
//! `udel_gore_stereo` stream (or a simulated 60 s stream when `../shared` is absent), with
//! the stage breakdown and the ratios the paper reports. Times are medians over frames of one
//! run; Basalt's and OpenVINS's figures on the same measurements are printed beside them.
//!
//! `cargo bench -p rootvio-benches --bench smoother` (build flags as set in RUSTFLAGS; run it
//! once with `RUSTFLAGS="-C target-cpu=native"` for the native figures).
//! `SMOOTHER_BENCH_FRAMES=N` limits the frames per run (default: all).

use backend::{Backend, GroundTruth};
use smoother::{MargKind, OptKind, Smoother, SmootherConfig};
use std::path::{Path, PathBuf};

struct Row {
    name: String,
    ate_m: f64,
    median_ms: f64,
    mean_ms: f64,
    p95_ms: f64,
    opt_ms: f64,
    marg_ms: f64,
    stages: Vec<(String, f64)>,
}

fn run<S: sqrt::SqrtScalar>(dir: &Path, cfg: SmootherConfig, max_frames: usize) -> Row {
    let (ds, rig, rows, gt) = rootvio_benches::stream_truth(dir);
    let name = format!("{:?}/{:?} {} {}t", cfg.opt, cfg.marg, S::NAME, cfg.threads).to_lowercase();
    let mut sm = Smoother::<S>::new(cfg, &rig, false, Some(GroundTruth::new(rows))).unwrap();
    let (out, ate_m) = rootvio_benches::run_stream(&mut sm, &ds, &rig, &gt, max_frames);
    let frames = out.frame_ms.len() as f64;
    let st = out.frame_ms.stats();
    let (mean_ms, median_ms, p95_ms) = (st.mean, st.median, st.p95);
    let d = sm.diagnostics();
    let per = |k: &str| d.stages.get(k).map(|s| s.total_ms / frames).unwrap_or(0.0);
    let opt_ms = [
        "linearize",
        "nullspace_qr",
        "factors",
        "rcs",
        "solve",
        "back_substitute",
        "cost",
    ]
    .iter()
    .map(|k| per(k))
    .sum();
    let marg_ms = per("marginalize");
    Row {
        name,
        ate_m,
        median_ms,
        mean_ms,
        p95_ms,
        opt_ms,
        marg_ms,
        stages: d.stages.keys().map(|k| (k.clone(), per(k))).collect(),
    }
}

fn main() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/streams/udel_gore_stereo");
    let _tmp;
    let dir = if shared.is_dir() {
        shared
    } else {
        let t = tempfile_dir();
        let mut cfg = sim::SimConfig::new(sim::OutputFormat::Stream);
        cfg.duration_s = Some(60.0);
        sim::simulate(&cfg, &t, &|_, _| {}).expect("simulate");
        _tmp = t.clone();
        t
    };
    let max_frames: usize = std::env::var("SMOOTHER_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    println!(
        "stream {} (frames per run: {}), RUSTFLAGS={:?}",
        dir.display(),
        if max_frames == usize::MAX {
            "all".to_string()
        } else {
            max_frames.to_string()
        },
        option_env!("RUSTFLAGS").unwrap_or("")
    );
    let mut rows = Vec::new();
    for opt in [OptKind::Ns, OptKind::Sc] {
        for marg in [MargKind::Sqrt, MargKind::Sc] {
            for prec in ["f64", "f32"] {
                let cfg = SmootherConfig {
                    opt,
                    marg,
                    threads: 1,
                    ..Default::default()
                };
                let r = if prec == "f32" {
                    run::<f32>(&dir, cfg, max_frames)
                } else {
                    run::<f64>(&dir, cfg, max_frames)
                };
                eprintln!("  done {}", r.name);
                rows.push(r);
            }
        }
    }
    for prec in ["f64", "f32"] {
        let cfg = SmootherConfig {
            threads: 2,
            ..Default::default()
        };
        rows.push(if prec == "f32" {
            run::<f32>(&dir, cfg, max_frames)
        } else {
            run::<f64>(&dir, cfg, max_frames)
        });
    }
    println!(
        "\n| opt/marg precision threads | ATE SE3 m | ms/frame median | mean | p95 | optimization ms/frame | marginalization ms/frame |"
    );
    println!("|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.4} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            r.name, r.ate_m, r.median_ms, r.mean_ms, r.p95_ms, r.opt_ms, r.marg_ms
        );
    }
    let find = |n: &str| rows.iter().find(|r| r.name == n);
    if let (Some(a), Some(b)) = (find("ns/sqrt f32 1t"), find("sc/sc f64 1t")) {
        println!(
            "\nsqrt-f32 / SC-f64: per frame {:.2}, optimization {:.2} (seed 001 Table 4: 0.52 total)",
            a.median_ms / b.median_ms,
            a.opt_ms / b.opt_ms
        );
    }
    if let (Some(a), Some(b)) = (find("ns/sqrt f32 1t"), find("ns/sqrt f64 1t")) {
        println!("f64 / f32 (ns/sqrt): {:.2}", b.median_ms / a.median_ms);
    }
    if let (Some(a), Some(b)) = (find("ns/sqrt f64 1t"), find("ns/sqrt f64 2t")) {
        println!(
            "1 thread / 2 threads (ns/sqrt f64): {:.2}",
            a.median_ms / b.median_ms
        );
    }
    println!(
        "reference on the same measurements: Basalt sqrt-VIO f32 median 4.444 ms (-march=native), 8.390 ms (no -march); f64 6.956 / 15.564 ms; OpenVINS 10.656 ms (no -march)"
    );
    if let Some(r) = find("ns/sqrt f32 1t") {
        println!("\nstage breakdown, ns/sqrt f32, ms/frame:");
        for (k, v) in &r.stages {
            println!("  {k:16} {v:.3}");
        }
    }
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("rootvio-smoother-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
