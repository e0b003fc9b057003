//! Front-end tracker benchmark on rendered EuRoC-like stereo images (752×480, the real EuRoC
//! calibration, 20 Hz): ms per stereo frame (median over runs), points tracked, track lengths
//! and pixel error against the simulator's true projections, for our `frontend` and for the
//! `patch-tracker` crate (Basalt-style patch flow) on the same images.
//!
//! The truth of a track is the scene point hit by the ray of its first cam0 observation
//! (ray cast in the rendered scene), projected with the true pose into every later frame and
//! camera. `FRONTEND_BENCH_SECONDS` (default 4) sets the sequence length.

use calib::Rig;
use frontend::{FrontEnd, FrontEndConfig};
use geometry::SE3;
use geometry::spline::SplineSE3;
use measurement::{FeatureFrame, GrayImage, ImageFrame};
#[cfg(feature = "tracker-comparison")]
use measurement::{FeatureObs, Pixels};
use nalgebra::{Vector2, Vector3};
use rootvio_benches::median;
use sim::render::{CameraLut, Shot, render};
use sim::rigs::{EUROC_NOISE, euroc_rig};
use sim::scene::{Scene, V3, room_around};
use std::collections::HashMap;
use std::time::Instant;

const T0: i64 = 1_000_000_000_000;
const RUNS: usize = 5;

fn runs() -> usize {
    if std::env::var("FRONTEND_BENCH_QUICK").is_ok() {
        1
    } else {
        RUNS
    }
}

struct Rendered {
    rig: Rig,
    scene: Scene,
    poses: Vec<Vec<SE3<f64>>>,
    frames: Vec<ImageFrame>,
}

fn render_flight(rig: Rig, seconds: f64, seed: u64) -> Rendered {
    let samples = sim::paths::room_flight(T0, seconds, seed, &rig.cameras[0].t_i_c);
    let spline = SplineSE3::fit(&samples, sim::paths::SAMPLE_DT_NS).expect("spline");
    let path: Vec<Vector3<f64>> = (0..=(seconds * 10.0) as i64)
        .map(|k| spline.pose(T0 + k * 100_000_000).t)
        .collect();
    let scene = room_around(&path, 1.3, seed);
    let luts: Vec<CameraLut> = rig
        .cameras
        .iter()
        .map(|c| CameraLut::new(&c.camera, c.width as usize, c.height as usize))
        .collect();
    let n = (seconds * 20.0) as usize + 1;
    let mut poses = Vec::new();
    let mut frames = Vec::new();
    for k in 0..n {
        let t = T0 + k as i64 * 50_000_000;
        let t_w_i = spline.pose(t);
        let tw: Vec<SE3<f64>> = rig.cameras.iter().map(|c| t_w_i * c.t_i_c).collect();
        let images = (0..rig.cameras.len())
            .map(|ci| {
                let c = &rig.cameras[ci];
                let shot = Shot {
                    exposure: (1.0 + 0.1 * (k as f32 * 0.15).sin()) * (1.0 - 0.03 * ci as f32),
                    noise_std: 1.5,
                    noise_seed: (k * 7 + ci) as u32,
                };
                let mut img = vec![0u8; (c.width * c.height) as usize];
                render(&scene, &luts[ci], &tw[ci], &shot, &mut img);
                GrayImage::from_u8(c.width, c.height, img)
            })
            .collect();
        poses.push(tw);
        frames.push(ImageFrame { t_ns: t, images });
    }
    Rendered {
        rig,
        scene,
        poses,
        frames,
    }
}

struct Eval {
    err0: Vec<f64>,
    err1: Vec<f64>,
    lengths: Vec<f64>,
    pts0: f64,
    pts1: f64,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn evaluate(r: &Rendered, out: &[FeatureFrame]) -> Eval {
    let mut lm: HashMap<u64, Option<Vector3<f64>>> = HashMap::new();
    let mut len: HashMap<u64, usize> = HashMap::new();
    let (mut err0, mut err1) = (Vec::new(), Vec::new());
    let (mut n0, mut n1) = (0usize, 0usize);
    for (ff, tw) in out.iter().zip(&r.poses) {
        n0 += ff.cams[0].len();
        n1 += ff.cams.get(1).map_or(0, |c| c.len());
        for o in &ff.cams[0] {
            *len.entry(o.id).or_default() += 1;
            lm.entry(o.id).or_insert_with(|| {
                let b = r.rig.cameras[0]
                    .camera
                    .unproject(&Vector2::new(o.uv[0], o.uv[1]))?;
                let d = tw[0].r.matrix() * b;
                let o3: V3 = tw[0].t.cast();
                let hit = r.scene.raycast(&o3, &d.cast())?;
                Some(tw[0].t + d * hit.t as f64)
            });
        }
        for (c, obs) in ff.cams.iter().enumerate() {
            for o in obs {
                let Some(Some(x)) = lm.get(&o.id) else {
                    continue;
                };
                let Some(uv) = r.rig.cameras[c].camera.project(&tw[c].inverse().act(x)) else {
                    continue;
                };
                let e = (uv - Vector2::new(o.uv[0], o.uv[1])).norm();
                if c == 0 { &mut err0 } else { &mut err1 }.push(e);
            }
        }
    }
    let nf = out.len().max(1) as f64;
    Eval {
        err0,
        err1,
        lengths: len.into_values().map(|l| l as f64).collect(),
        pts0: n0 as f64 / nf,
        pts1: n1 as f64 / nf,
    }
}

fn report(name: &str, ms: f64, ms_med: f64, mut e: Eval) {
    let n_tracks = e.lengths.len();
    let mean_len = e.lengths.iter().sum::<f64>() / n_tracks.max(1) as f64;
    let med_len = percentile(&mut e.lengths, 0.5);
    println!(
        "{name:<40} {ms:>8.2} {ms_med:>8.2} {:>7.1} {:>7.1} {n_tracks:>7} {mean_len:>6.1} {med_len:>5.0} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
        e.pts0,
        e.pts1,
        percentile(&mut e.err0, 0.5),
        percentile(&mut e.err0, 0.95),
        percentile(&mut e.err1, 0.5),
        percentile(&mut e.err1, 0.95),
    );
}

/// Runs `step` over all frames `RUNS` times (fresh state each run, built by `make`); returns
/// (median over runs of the mean ms per frame, median per-frame ms of the last run, output
/// of the last run).
fn time_runs<T, M: FnMut() -> T, S: FnMut(&mut T, &ImageFrame) -> FeatureFrame>(
    frames: &[ImageFrame],
    mut make: M,
    mut step: S,
) -> (f64, f64, Vec<FeatureFrame>) {
    let mut means = Vec::new();
    let mut per_frame = Vec::new();
    let mut out = Vec::new();
    for _ in 0..runs() {
        let mut st = make();
        out.clear();
        per_frame.clear();
        for f in frames {
            let t = Instant::now();
            let ff = step(&mut st, f);
            per_frame.push(t.elapsed().as_secs_f64() * 1e3);
            out.push(ff);
        }
        // The first frame (detection only, cold buffers) is not a steady-state frame.
        means.push(per_frame[1..].iter().sum::<f64>() / (per_frame.len() - 1) as f64);
    }
    (median(means), median(per_frame[1..].to_vec()), out)
}

#[cfg(feature = "tracker-comparison")]
fn to_image_crate(g: &GrayImage) -> image::GrayImage {
    let data = match &g.pixels {
        Pixels::U8(p) => p.clone(),
        Pixels::U16(p) => p.iter().map(|&v| (v >> 8) as u8).collect(),
    };
    image::GrayImage::from_raw(g.width, g.height, data).expect("buffer size")
}

#[cfg(feature = "tracker-comparison")]
fn patch_tracker_frame(
    pt: &mut patch_tracker::StereoPatchTracker,
    imgs: &[image::GrayImage],
    t_ns: i64,
) -> FeatureFrame {
    pt.process_frame(&imgs[0], &imgs[1]);
    let cams = pt
        .get_track_points()
        .iter()
        .map(|m| {
            let mut v: Vec<FeatureObs> = m
                .iter()
                .map(|(&id, &(x, y))| FeatureObs {
                    id: id as u64,
                    uv: [x as f64, y as f64],
                })
                .collect();
            v.sort_by_key(|o| o.id);
            v
        })
        .collect();
    FeatureFrame { t_ns, cams }
}

fn main() {
    let seconds: f64 = std::env::var("FRONTEND_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4.0);
    let t = Instant::now();
    let r = render_flight(euroc_rig(20.0, 200.0, EUROC_NOISE), seconds, 5);
    println!(
        "\n## front end on rendered EuRoC-like stereo ({} frames 752×480, rendered in {:.1} s; {RUNS} runs)",
        r.frames.len(),
        t.elapsed().as_secs_f64()
    );
    println!(
        "{:<40} {:>8} {:>8} {:>7} {:>7} {:>7} {:>6} {:>5} {:>6} {:>6} {:>6} {:>6}",
        "tracker",
        "ms/fr",
        "med ms",
        "pts c0",
        "pts c1",
        "tracks",
        "len",
        "medl",
        "e0 med",
        "e0 p95",
        "e1 med",
        "e1 p95"
    );
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let ours = |cfg: FrontEndConfig| {
        let rig = &r.rig;
        time_runs(
            &r.frames,
            || FrontEnd::new(cfg.clone(), rig).expect("front end"),
            |fe, f| fe.process(f).expect("process"),
        )
    };
    let mut seq = FrontEndConfig {
        parallel: false,
        ..FrontEndConfig::default()
    };
    if let Ok(j) = std::env::var("FRONTEND_BENCH_CONFIG") {
        seq = serde_json::from_str(&j).expect("FRONTEND_BENCH_CONFIG");
    }
    let (ms, md, out) = ours(seq.clone());
    report("frontend (1 thread)", ms, md, evaluate(&r, &out));
    {
        // Stage times and counts of one more sequential pass.
        let mut fe = FrontEnd::new(seq.clone(), &r.rig).expect("front end");
        let mut t = [0u64; 4];
        let mut c = [0usize; 8];
        for f in &r.frames {
            fe.process(f).expect("process");
            let s = fe.stats();
            for (a, b) in t.iter_mut().zip(s.time_us) {
                *a += b as u64;
            }
            for (a, b) in c.iter_mut().zip([
                s.tracked,
                s.lost,
                s.detected,
                s.secondary_tracked,
                s.secondary_lost,
                s.stereo_matched,
                s.epipolar_rejected,
                s.alive,
            ]) {
                *a += b;
            }
        }
        let nf = r.frames.len() as f64;
        println!(
            "  stages ms/frame: pyramids {:.2}, tracking {:.2}, detection {:.2}, stereo {:.2}; per frame: tracked {:.1}, lost {:.1}, detected {:.1}, cam1 tracked {:.1}, cam1 lost {:.1}, stereo matched {:.1}, epipolar rejected {:.1}",
            t[0] as f64 / nf / 1e3,
            t[1] as f64 / nf / 1e3,
            t[2] as f64 / nf / 1e3,
            t[3] as f64 / nf / 1e3,
            c[0] as f64 / nf,
            c[1] as f64 / nf,
            c[2] as f64 / nf,
            c[3] as f64 / nf,
            c[4] as f64 / nf,
            c[5] as f64 / nf,
            c[6] as f64 / nf,
        );
    }
    if std::env::var("FRONTEND_BENCH_QUICK").is_ok() {
        return;
    }
    let (ms, md, out) = ours(FrontEndConfig::default());
    report(
        &format!("frontend (rayon, {} threads)", rayon::current_num_threads()),
        ms,
        md,
        evaluate(&r, &out),
    );
    let (ms, md, out) = ours(FrontEndConfig {
        adaptive_levels: true,
        ..seq.clone()
    });
    report(
        "frontend adaptive levels (1 thread)",
        ms,
        md,
        evaluate(&r, &out),
    );
    let (ms, md, out) = ours(FrontEndConfig {
        grid_size: 40,
        ..seq.clone()
    });
    report("frontend grid 40 (1 thread)", ms, md, evaluate(&r, &out));
    let (ms, md, out) = ours(FrontEndConfig {
        pattern: frontend::Pattern::Pattern52,
        ..seq.clone()
    });
    report("frontend pattern52 (1 thread)", ms, md, evaluate(&r, &out));

    #[cfg(feature = "tracker-comparison")]
    patch_tracker_rows(&r, &one);
    #[cfg(not(feature = "tracker-comparison"))]
    {
        let _ = &one;
        println!("(patch-tracker comparison: run with --features tracker-comparison)");
    }
    println!(
        "(ms/fr: median over runs of the mean per frame, first frame excluded; med ms: median frame of the last run;\n pts: observations per frame; len/medl: mean/median track length in frames; e: px error vs true projection, cam0/cam1)"
    );
}

/// patch-tracker on the same images (converted to image::GrayImage outside the timing).
#[cfg(feature = "tracker-comparison")]
fn patch_tracker_rows(r: &Rendered, one: &rayon::ThreadPool) {
    let imgs: Vec<Vec<image::GrayImage>> = r
        .frames
        .iter()
        .map(|f| f.images.iter().map(to_image_crate).collect())
        .collect();
    let idx: Vec<ImageFrame> = (0..imgs.len())
        .map(|k| ImageFrame {
            t_ns: k as i64,
            images: Vec::new(),
        })
        .collect();
    for (levels, grid) in [(4u32, 20u32), (3, 25)] {
        let run = || {
            time_runs(
                &idx,
                || patch_tracker::StereoPatchTracker::new(levels, grid),
                |pt, f| {
                    let mut ff = patch_tracker_frame(pt, &imgs[f.t_ns as usize], f.t_ns);
                    ff.t_ns = r.frames[f.t_ns as usize].t_ns;
                    ff
                },
            )
        };
        let (ms, md, out) = one.install(run);
        report(
            &format!("patch-tracker {levels} lv grid {grid} (1 thr)"),
            ms,
            md,
            evaluate(r, &out),
        );
        let (ms, md, out) = run();
        report(
            &format!("patch-tracker {levels} lv grid {grid} (rayon)"),
            ms,
            md,
            evaluate(r, &out),
        );
    }
}
