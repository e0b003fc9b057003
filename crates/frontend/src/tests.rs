//! Unit tests (pyramid, sampling, FAST, patch tracking on synthetic motion, config, bad input)
//! and the rendered-sequence test against the simulator's true projections.

use crate::fast::Fast;
use crate::image::{ImageF32, Pyramid, half_size};
use crate::patch::{Pattern, TrackParams, track, track_fb};
use crate::{FrontEnd, FrontEndConfig, FrontEndError};
use calib::Rig;
use camera::Camera;
use geometry::SE3;
use geometry::spline::SplineSE3;
use measurement::{FeatureFrame, GrayImage, ImageFrame, Pixels};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::render::{CameraLut, Shot, render};
use sim::rigs::{EUROC_NOISE, euroc_rig};
use sim::scene::{Scene, V3, room_around};
use std::collections::HashMap;

/// A smooth random texture: a sum of sinusoids with wavelengths 16–64 px.
struct Texture {
    waves: Vec<(f32, f32, f32, f32)>,
}

impl Texture {
    fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let waves = (0..40)
            .map(|_| {
                let lambda: f32 = rng.random_range(16.0..64.0);
                let ang: f32 = rng.random_range(0.0..std::f32::consts::TAU);
                let k = std::f32::consts::TAU / lambda;
                let amp = rng.random_range(3.0..12.0) * (lambda / 20.0).sqrt();
                (
                    k * ang.cos(),
                    k * ang.sin(),
                    rng.random_range(0.0..6.3),
                    amp,
                )
            })
            .collect();
        Self { waves }
    }

    fn value(&self, x: f32, y: f32) -> f32 {
        let mut v = 128.0;
        for &(kx, ky, ph, a) in &self.waves {
            v += a * (kx * x + ky * y + ph).sin();
        }
        v
    }

    /// The texture seen through `x_tex = R (x − c) + c + t` (so image content moves by the
    /// inverse map), times `gain`.
    fn render(&self, w: usize, h: usize, rot: f32, t: [f32; 2], gain: f32) -> ImageF32 {
        let (s, co) = rot.sin_cos();
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        let mut img = ImageF32::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                let xt = co * dx - s * dy + cx + t[0];
                let yt = s * dx + co * dy + cy + t[1];
                img.data[y * w + x] = gain * self.value(xt, yt);
            }
        }
        img
    }
}

#[test]
fn interp_grad_is_exact_on_planes_and_pyramid_keeps_constants() {
    let (w, h) = (37, 23);
    let mut img = ImageF32::new(w, h);
    for y in 0..h {
        for x in 0..w {
            img.data[y * w + x] = 3.0 + 0.5 * x as f32 - 0.25 * y as f32;
        }
    }
    for &(x, y) in &[(0.0f32, 0.0f32), (3.3, 7.9), (35.99, 21.5), (36.0, 22.0)] {
        let s = img.interp_grad(x, y);
        assert!((s.v - (3.0 + 0.5 * x - 0.25 * y)).abs() < 1e-4);
        assert!((s.gx - 0.5).abs() < 1e-5 && (s.gy + 0.25).abs() < 1e-5);
        assert_eq!(s.v, img.interp(x, y));
    }
    // Constant images stay constant on every level, for odd and tiny sizes.
    for &(w, h) in &[(37usize, 23usize), (5, 3), (2, 2), (1, 1), (64, 48)] {
        let p = Pyramid::from_f32(
            ImageF32 {
                width: w,
                height: h,
                data: vec![7.5; w * h],
            },
            4,
        );
        let (mut ew, mut eh) = (w, h);
        for l in &p.levels {
            assert_eq!((l.width, l.height), (ew, eh));
            assert!(l.data.iter().all(|&v| (v - 7.5).abs() < 1e-5));
            (ew, eh) = (half_size(ew), half_size(eh));
        }
    }
    // The binomial filter keeps a linear ramp (interior, centred on even pixels).
    let p = Pyramid::from_f32(img.clone(), 1);
    let l1 = &p.levels[1];
    for y in 1..l1.height - 1 {
        for x in 1..l1.width - 1 {
            let want = img.at(2 * x, 2 * y);
            assert!((l1.at(x, y) - want).abs() < 1e-4);
        }
    }
}

#[test]
fn sixteen_bit_pyramid_equals_eight_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (w, h) = (61, 45);
    let d8: Vec<u8> = (0..w * h).map(|_| rng.random()).collect();
    let d16: Vec<u16> = d8.iter().map(|&v| v as u16 * 256).collect();
    let (mut p8, mut p16) = (Pyramid::default(), Pyramid::default());
    p8.build(&GrayImage::from_u8(w as u32, h as u32, d8), 3, 1.0 / 256.0);
    p16.build(
        &GrayImage {
            width: w as u32,
            height: h as u32,
            pixels: Pixels::U16(d16),
        },
        3,
        1.0 / 256.0,
    );
    assert_eq!(p8.levels, p16.levels);
}

#[test]
fn fast_finds_the_corners_of_a_square() {
    let (w, h) = (60, 50);
    let mut img = ImageF32::new(w, h);
    for y in 20..35 {
        for x in 15..40 {
            img.data[y * w + x] = 200.0;
        }
    }
    let f = Fast::new(w);
    // Each quadrant holds one corner of the square.
    for (rect, corner) in [
        ((0, 0, 28, 27), (15, 20)),
        ((28, 0, 60, 27), (39, 20)),
        ((0, 27, 28, 50), (15, 34)),
        ((28, 27, 60, 50), (39, 34)),
    ] {
        let (x, y, s) = f.best_in_cell(&img, rect, &[40.0]).unwrap();
        assert!(
            (x as i32 - corner.0).abs() <= 2 && (y as i32 - corner.1).abs() <= 2,
            "corner {corner:?}: found ({x}, {y})"
        );
        assert!(s > 150.0, "score {s}");
    }
    // Edges and flat areas are not corners.
    assert!(f.best_in_cell(&img, (22, 0, 34, 50), &[40.0]).is_none());
    // Cascade: a faint square is found only at the lower threshold.
    let faint = ImageF32 {
        data: img.data.iter().map(|v| v * 0.06).collect(),
        ..img.clone()
    };
    assert!(
        f.best_in_cell(&faint, (0, 0, 28, 27), &[40.0, 20.0])
            .is_none()
    );
    assert!(
        f.best_in_cell(&faint, (0, 0, 28, 27), &[40.0, 20.0, 10.0])
            .is_some()
    );
}

fn params() -> TrackParams {
    TrackParams {
        levels: 3,
        max_iterations: 5,
        convergence_eps: 1e-3,
        max_recovered_dist2: 0.04,
        rotation_levels: 1,
    }
}

/// Where a point of image 0 appears in image 1 for [`Texture::render`]'s motion.
fn moved(p: [f32; 2], rot: f32, t: [f32; 2], w: usize, h: usize) -> [f32; 2] {
    // x_tex = R (x1 − c) + c + t = x0  →  x1 = Rᵀ (x0 − c − t) + c.
    let (s, co) = rot.sin_cos();
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let (dx, dy) = (p[0] - cx - t[0], p[1] - cy - t[1]);
    [co * dx + s * dy + cx, -s * dx + co * dy + cy]
}

#[test]
fn tracking_recovers_synthetic_shift_and_rotation() {
    let (w, h) = (320, 240);
    let tex = Texture::new(11);
    let img0 = tex.render(w, h, 0.0, [0.0, 0.0], 1.0);
    let pattern = Pattern::Pattern51.points();
    let mut worst = 0.0f32;
    for (rot_deg, t, gain) in [
        (0.0f32, [3.0f32, -2.0f32], 1.0f32),
        (0.0f32, [0.0f32, 0.0f32], 1.0f32),
        (0.0f32, [3.3f32, -1.7f32], 1.0f32),
        (2.0, [-6.4, 4.1], 1.0),
        (5.0, [10.2, 7.7], 1.2),
        (-3.0, [0.4, 0.2], 0.8),
    ] {
        let rot = rot_deg.to_radians();
        let img1 = tex.render(w, h, rot, t, gain);
        let (p0, p1) = (
            Pyramid::from_f32(img0.clone(), 3),
            Pyramid::from_f32(img1, 3),
        );
        let mut errs = Vec::new();
        for gy in 0..6 {
            for gx in 0..8 {
                let p = [40.0 + gx as f32 * 33.3, 40.0 + gy as f32 * 31.7];
                let truth = moved(p, rot, t, w, h);
                let Some(got) = track_fb(&p0, &p1, p, p, &pattern, &params()) else {
                    continue;
                };
                errs.push(((got[0] - truth[0]).powi(2) + (got[1] - truth[1]).powi(2)).sqrt());
            }
        }
        errs.sort_by(f32::total_cmp);
        let (med, p90, max) = (
            errs[errs.len() / 2],
            errs[errs.len() * 9 / 10],
            errs[errs.len() - 1],
        );
        println!(
            "rot {rot_deg}° shift {t:?} gain {gain}: {} of 48 tracked, error median {med:.4} px, p90 {p90:.4} px, max {max:.4} px",
            errs.len()
        );
        assert!(errs.len() >= 44, "{} of 48 tracked", errs.len());
        assert!(med < 0.05 && p90 < 0.1, "median {med} px, p90 {p90} px");
        worst = worst.max(max);
    }
    assert!(worst < 0.3, "max error {worst} px");
    // A flat image cannot be tracked; nor a point outside.
    let flat = Pyramid::from_f32(
        ImageF32 {
            width: w,
            height: h,
            data: vec![50.0; w * h],
        },
        3,
    );
    let p0 = Pyramid::from_f32(img0, 3);
    assert!(
        track(
            &flat,
            &flat,
            [100.0, 100.0],
            [100.0, 100.0],
            &pattern,
            &params()
        )
        .is_none()
    );
    assert!(track(&p0, &p0, [-5.0, 100.0], [-5.0, 100.0], &pattern, &params()).is_none());
    assert!(track(&p0, &p0, [1.0, 1.0], [1.0, 1.0], &pattern, &params()).is_none());
}

/// The forward–backward check rejects tracks into an unrelated image, whatever the guess (the
/// backward track uses only the levels that cover how far the forward one moved: a wrong
/// forward result must still fail the round trip), and keeps correct tracks from a guess
/// 9 px off.
#[test]
fn forward_backward_check_rejects_unrelated_images_and_keeps_offset_guesses() {
    let (w, h) = (320, 240);
    let img0 = Texture::new(11).render(w, h, 0.0, [0.0, 0.0], 1.0);
    let other = Texture::new(12).render(w, h, 0.0, [0.0, 0.0], 1.0);
    let t = [4.0f32, -3.0];
    let shifted = Texture::new(11).render(w, h, 0.0, t, 1.0);
    let pattern = Pattern::Pattern51.points();
    let p0 = Pyramid::from_f32(img0, 3);
    let (p_other, p_shift) = (Pyramid::from_f32(other, 3), Pyramid::from_f32(shifted, 3));
    let (mut wrong, mut kept, mut n) = (0, 0, 0);
    for gy in 0..6 {
        for gx in 0..8 {
            let p = [40.0 + gx as f32 * 33.3, 40.0 + gy as f32 * 31.7];
            for guess in [p, [p[0] + 6.0, p[1] - 5.0]] {
                n += 1;
                wrong += track_fb(&p0, &p_other, p, guess, &pattern, &params()).is_some() as usize;
            }
            let truth = moved(p, 0.0, t, w, h);
            let guess = [truth[0] + 7.0, truth[1] + 5.5];
            if let Some(got) = track_fb(&p0, &p_shift, p, guess, &pattern, &params()) {
                let e = ((got[0] - truth[0]).powi(2) + (got[1] - truth[1]).powi(2)).sqrt();
                assert!(e < 0.3, "{p:?}: {e} px off");
                kept += 1;
            }
        }
    }
    assert!(
        wrong * 20 <= n,
        "{wrong} of {n} tracks into an unrelated image kept"
    );
    assert!(kept >= 44, "{kept} of 48 kept from a guess 9 px off");
}

#[test]
fn config_serde_defaults_and_unknown_fields() {
    let c: FrontEndConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(c, FrontEndConfig::default());
    assert_eq!(
        (c.levels, c.max_iterations, c.max_recovered_dist2),
        (3, 5, 0.04)
    );
    let c: FrontEndConfig =
        serde_json::from_str(r#"{"levels": 4, "pattern": "pattern52", "grid_size": 30}"#).unwrap();
    assert_eq!(
        (c.levels, c.grid_size, c.pattern),
        (4, 30, Pattern::Pattern52)
    );
    let e = serde_json::from_str::<FrontEndConfig>(r#"{"level": 4}"#).unwrap_err();
    assert!(e.to_string().contains("unknown field"), "{e}");
    let s = serde_json::to_string(&FrontEndConfig::default()).unwrap();
    assert_eq!(
        serde_json::from_str::<FrontEndConfig>(&s).unwrap(),
        FrontEndConfig::default()
    );
    let rig = small_rig(2.0);
    let bad = FrontEndConfig {
        max_iterations: 0,
        ..Default::default()
    };
    assert!(matches!(
        FrontEnd::new(bad, &rig),
        Err(FrontEndError::Config(_))
    ));
    let bad = FrontEndConfig {
        fast_min_threshold: 80.0,
        ..Default::default()
    };
    assert!(FrontEnd::new(bad, &rig).is_err());
    let no_cams = Rig {
        cameras: vec![],
        ..rig.clone()
    };
    assert!(FrontEnd::new(FrontEndConfig::default(), &no_cams).is_err());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let rig = small_rig(2.0);
    let mut fe = FrontEnd::new(FrontEndConfig::default(), &rig).unwrap();
    let (w, h) = (rig.cameras[0].width, rig.cameras[0].height);
    let good = GrayImage::from_u8(w, h, vec![100; (w * h) as usize]);
    let wrong = GrayImage::from_u8(w + 2, h, vec![100; ((w + 2) * h) as usize]);
    let frame = |imgs: Vec<GrayImage>| ImageFrame {
        t_ns: 5,
        images: imgs,
    };
    let e = fe
        .process(&frame(vec![good.clone(), wrong.clone()]))
        .unwrap_err();
    assert!(matches!(e, FrontEndError::ImageSize { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("cam1") && msg.contains("378×240"), "{msg}");
    let e = fe.process(&frame(vec![good.clone()])).unwrap_err();
    assert!(matches!(e, FrontEndError::ImageCount { .. }), "{e}");
    let short = GrayImage {
        width: w,
        height: h,
        pixels: Pixels::U16(vec![0; 10]),
    };
    let e = fe.process(&frame(vec![good.clone(), short])).unwrap_err();
    assert!(matches!(e, FrontEndError::PixelCount { .. }), "{e}");
    // After errors the front end still works, and a flat image yields no features.
    let f = fe.process(&frame(vec![good.clone(), good])).unwrap();
    assert_eq!(f.cams.len(), 2);
    assert!(f.cams[0].is_empty());
    // A calibration smaller than 16×16 is refused.
    let mut tiny = rig.clone();
    tiny.cameras[0].width = 10;
    assert!(FrontEnd::new(FrontEndConfig::default(), &tiny).is_err());
}

// ---------------------------------------------------------------------------------------------
// Rendered sequence.

const T0: i64 = 1_000_000_000_000;

/// The EuRoC rig with images shrunk by `k` (intrinsics scaled, distortion kept).
fn small_rig(k: f64) -> Rig {
    let mut rig = euroc_rig(20.0, 200.0, EUROC_NOISE);
    for c in &mut rig.cameras {
        let mut p: Vec<f64> = c.camera.params();
        for v in &mut p[..4] {
            *v /= k;
        }
        c.camera = Camera::from_params(c.camera.kind(), &p).unwrap();
        c.width = (c.width as f64 / k) as u32;
        c.height = (c.height as f64 / k) as u32;
    }
    rig
}

/// A rendered stereo flight: images and what is needed for the true projections.
struct Rendered {
    rig: Rig,
    scene: Scene,
    /// Per frame: time and T_w_c per camera.
    poses: Vec<(i64, Vec<SE3<f64>>)>,
    frames: Vec<ImageFrame>,
}

fn render_flight(rig: Rig, seconds: f64, seed: u64) -> Rendered {
    let samples = sim::paths::room_flight(T0, seconds, seed, &rig.cameras[0].t_i_c);
    let spline = SplineSE3::fit(&samples, sim::paths::SAMPLE_DT_NS).unwrap();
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
        let images = rig
            .cameras
            .iter()
            .enumerate()
            .map(|(ci, c)| {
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
        poses.push((t, tw));
        frames.push(ImageFrame { t_ns: t, images });
    }
    Rendered {
        rig,
        scene,
        poses,
        frames,
    }
}

/// Pixel errors of tracked points against the true projections of the landmark each track
/// started on, track lengths and points per frame.
#[derive(Debug)]
struct Eval {
    errors: Vec<f64>,
    stereo_errors: Vec<f64>,
    lengths: Vec<usize>,
    per_frame: Vec<[usize; 2]>,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn evaluate(r: &Rendered, out: &[FeatureFrame]) -> Eval {
    let mut landmarks: HashMap<u64, Option<Vector3<f64>>> = HashMap::new();
    let mut len: HashMap<u64, usize> = HashMap::new();
    let mut ev = Eval {
        errors: Vec::new(),
        stereo_errors: Vec::new(),
        lengths: Vec::new(),
        per_frame: Vec::new(),
    };
    for (ff, (_, tw)) in out.iter().zip(&r.poses) {
        ev.per_frame.push([ff.cams[0].len(), ff.cams[1].len()]);
        for o in &ff.cams[0] {
            *len.entry(o.id).or_default() += 1;
            landmarks.entry(o.id).or_insert_with(|| {
                // The landmark: where the ray of the first observation meets the scene.
                let cam = &r.rig.cameras[0].camera;
                let b = cam.unproject(&Vector2::new(o.uv[0], o.uv[1]))?;
                let d = tw[0].r.matrix() * b;
                let o3: V3 = tw[0].t.cast();
                let hit = r.scene.raycast(&o3, &d.cast())?;
                Some(tw[0].t + d * hit.t as f64)
            });
        }
        for (c, obs) in ff.cams.iter().enumerate() {
            for o in obs {
                let Some(Some(x)) = landmarks.get(&o.id) else {
                    continue;
                };
                let Some(uv) = r.rig.cameras[c].camera.project(&tw[c].inverse().act(x)) else {
                    continue;
                };
                let e = (uv - Vector2::new(o.uv[0], o.uv[1])).norm();
                if c == 0 {
                    ev.errors.push(e);
                } else {
                    ev.stereo_errors.push(e);
                }
            }
        }
    }
    ev.lengths = len.into_values().collect();
    ev
}

#[test]
fn forward_tracks_start_at_the_level_their_last_error_needs() {
    use super::fwd_levels;
    assert_eq!(fwd_levels(f32::NAN, 3), 3);
    assert_eq!(fwd_levels(0.0, 3), 1);
    assert_eq!(fwd_levels(0.2, 3), 1);
    assert_eq!(fwd_levels(0.5, 3), 2);
    assert_eq!(fwd_levels(1.4, 3), 2);
    assert_eq!(fwd_levels(1.6, 3), 3);
    assert_eq!(fwd_levels(50.0, 3), 3);
    assert_eq!(fwd_levels(0.0, 0), 0);
}

#[test]
fn rendered_sequence_tracks_agree_with_true_projections() {
    let t = std::time::Instant::now();
    let r = render_flight(small_rig(2.0), 3.0, 5);
    let t_render = t.elapsed().as_secs_f64();
    let mut cfg = FrontEndConfig {
        grid_size: 25,
        detection_border: 10,
        ..Default::default()
    };
    if let Ok(s) = std::env::var("FRONTEND_TEST_CONFIG") {
        cfg = serde_json::from_str(&s).unwrap();
    }
    let mut fe = FrontEnd::new(cfg.clone(), &r.rig).unwrap();
    let t = std::time::Instant::now();
    let out: Vec<FeatureFrame> = r.frames.iter().map(|f| fe.process(f).unwrap()).collect();
    let t_fe = t.elapsed().as_secs_f64();
    let mut ev = evaluate(&r, &out);
    let n_err = ev.errors.len();
    let (med, p95) = (
        percentile(&mut ev.errors, 0.5),
        percentile(&mut ev.errors, 0.95),
    );
    let (smed, sp95) = (
        percentile(&mut ev.stereo_errors, 0.5),
        percentile(&mut ev.stereo_errors, 0.95),
    );
    let mean_len = ev.lengths.iter().sum::<usize>() as f64 / ev.lengths.len() as f64;
    let mut lens: Vec<f64> = ev.lengths.iter().map(|&l| l as f64).collect();
    let med_len = percentile(&mut lens, 0.5);
    let pts0 = ev.per_frame.iter().map(|p| p[0]).sum::<usize>() as f64 / ev.per_frame.len() as f64;
    let pts1 = ev.per_frame.iter().map(|p| p[1]).sum::<usize>() as f64 / ev.per_frame.len() as f64;
    println!(
        "rendered {} stereo frames {}×{} in {t_render:.2} s; front end {:.2} ms/frame ({} build)",
        r.frames.len(),
        r.rig.cameras[0].width,
        r.rig.cameras[0].height,
        1e3 * t_fe / r.frames.len() as f64,
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }
    );
    println!(
        "cam0: {n_err} observations, error median {med:.3} px, p95 {p95:.3} px; cam1: median {smed:.3} px, p95 {sp95:.3} px"
    );
    println!(
        "tracks {}: length mean {mean_len:.1}, median {med_len} frames; points per frame cam0 {pts0:.1}, cam1 {pts1:.1}",
        ev.lengths.len()
    );
    assert!(med < 0.2, "median error {med} px");
    assert!(p95 < 1.0, "p95 error {p95} px");
    assert!(smed < 0.3, "cam1 median error {smed} px");
    assert!(sp95 < 1.2, "cam1 p95 error {sp95} px");
    assert!(pts0 > 100.0, "{pts0} points per frame");
    assert!(pts1 > 0.4 * pts0, "cam1 {pts1} of cam0 {pts0}");
    assert!(mean_len > 5.0, "mean track length {mean_len}");

    // Starting each track at the level its last prediction error needs (`adaptive_levels`)
    // keeps the tracks: as many points, within 15 % of the whole pyramid's p95 error.
    let mut ad = FrontEnd::new(
        FrontEndConfig {
            adaptive_levels: true,
            ..cfg.clone()
        },
        &r.rig,
    )
    .unwrap();
    let out_ad: Vec<FeatureFrame> = r.frames.iter().map(|f| ad.process(f).unwrap()).collect();
    let mut ev_ad = evaluate(&r, &out_ad);
    let p95_ad = percentile(&mut ev_ad.errors, 0.95);
    println!(
        "adaptive levels: {} observations, p95 {p95_ad:.3} px",
        ev_ad.errors.len()
    );
    assert!(ev_ad.errors.len() as f64 > 0.97 * n_err as f64);
    assert!(p95_ad < 1.15 * p95 + 0.02, "p95 {p95_ad} vs {p95}");

    // The same images as 16-bit give the same features (v · 256 · 1/256 is exact).
    let mut fe16 = FrontEnd::new(cfg, &r.rig).unwrap();
    for (f, want) in r.frames.iter().zip(&out).take(15) {
        let f16 = ImageFrame {
            t_ns: f.t_ns,
            images: f
                .images
                .iter()
                .map(|g| match &g.pixels {
                    Pixels::U8(p) => GrayImage {
                        width: g.width,
                        height: g.height,
                        pixels: Pixels::U16(p.iter().map(|&v| v as u16 * 256).collect()),
                    },
                    Pixels::U16(_) => unreachable!(),
                })
                .collect(),
        };
        assert_eq!(&fe16.process(&f16).unwrap(), want);
    }

    // Sequential and parallel runs agree exactly.
    let mut seq = FrontEnd::new(
        FrontEndConfig {
            parallel: false,
            ..fe.config().clone()
        },
        &r.rig,
    )
    .unwrap();
    for (f, want) in r.frames.iter().zip(&out).take(10) {
        assert_eq!(&seq.process(f).unwrap(), want);
    }
}
