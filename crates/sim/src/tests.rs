//! Cross-module tests of the simulator: IMU vs spline, stream geometry, stereo rendering
//! consistency, texture richness, determinism and round trips through the readers.

use crate::imu_gen::{GRAVITY, ImuGenerator, true_imu};
use crate::render::{CameraLut, Shot, render, render_depth};
use crate::rigs::{EUROC_NOISE, euroc_rig};
use crate::scene::{V3, room_around};
use crate::{OutputFormat, SimConfig, paths, simulate};
use calib::Rig;
use camera::Camera;
use geometry::spline::SplineSE3;
use geometry::{SE3, SO3};
use imu::ImuNoise;
use nalgebra::{Vector2, Vector3};
use std::collections::HashMap;
use std::path::Path;

const T0: i64 = 1_000_000_000_000;

fn flight_spline(seconds: f64) -> SplineSE3 {
    let rig = euroc_rig(20.0, 200.0, EUROC_NOISE);
    let s = paths::room_flight(T0, seconds, 7, &rig.cameras[0].t_i_c);
    SplineSE3::fit(&s, paths::SAMPLE_DT_NS).unwrap()
}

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

#[test]
fn noiseless_imu_integrates_to_the_spline() {
    let spline = flight_spline(8.0);
    let dt_ns = 500_000; // 2 kHz
    let t_a = T0 + 3_000_000_000;
    let n = 6000; // 3 s
    let rows: Vec<_> = ImuGenerator::new(&spline, ImuNoise::SIM_DEFAULT, t_a, dt_ns, n + 1, 0)
        .noiseless()
        .collect();
    let start = spline.pose(t_a);
    let (mut r, mut p, mut v) = (start.r, start.t, spline.velocity_world(t_a));
    let h = dt_ns as f64 * 1e-9;
    for w in rows.windows(2) {
        let (a, b) = (&w[0].sample, &w[1].sample);
        let wm = 0.5 * (a.gyro + b.gyro);
        let r_next = r * SO3::exp(&(wm * h));
        // Specific force of both ends in the world, averaged (trapezoid).
        let acc = 0.5 * (r.act(&a.accel) + r_next.act(&b.accel)) + GRAVITY;
        p += v * h + 0.5 * acc * h * h;
        v += acc * h;
        r = r_next;
    }
    let end = spline.pose(t_a + n as i64 * dt_ns);
    let dp = (p - end.t).norm();
    let dr = (end.r.inverse() * r).log().norm();
    let dv = (v - spline.velocity_world(t_a + n as i64 * dt_ns)).norm();
    assert!(
        dp < 2e-3 && dr < 1e-4 && dv < 2e-3,
        "dp {dp} m, dr {dr} rad, dv {dv} m/s"
    );
    // The motion is not trivial: it moved and turned.
    assert!((end.t - start.t).norm() > 0.5 && (start.r.inverse() * end.r).log().norm() > 0.3);
}

#[test]
fn imu_noise_has_the_discrete_std() {
    let spline = flight_spline(3.0);
    let noise = ImuNoise::SIM_DEFAULT;
    let dt_ns = 2_500_000;
    let rows: Vec<_> = ImuGenerator::new(&spline, noise, T0, dt_ns, 1200, 5).collect();
    let dt = dt_ns as f64 * 1e-9;
    let (mut sg, mut sa) = (0.0, 0.0);
    for r in &rows {
        let (w, f) = true_imu(&spline, r.sample.t_ns);
        sg += (r.sample.gyro - w - r.bias_gyro).norm_squared();
        sa += (r.sample.accel - f - r.bias_accel).norm_squared();
    }
    let n = 3.0 * rows.len() as f64;
    let (g, a) = ((sg / n).sqrt(), (sa / n).sqrt());
    let (eg, ea) = (
        noise.gyro_noise_density / dt.sqrt(),
        noise.accel_noise_density / dt.sqrt(),
    );
    assert!(
        (g / eg - 1.0).abs() < 0.06 && (a / ea - 1.0).abs() < 0.06,
        "gyro {g} vs {eg}, accel {a} vs {ea}"
    );
    // Biases start at zero and wander with std rw·√t.
    assert_eq!(rows[0].bias_gyro, Vector3::zeros());
    let t = rows.len() as f64 * dt;
    let bg = rows.last().unwrap().bias_accel.norm();
    assert!(bg > 0.0 && bg < 5.0 * noise.accel_random_walk * t.sqrt() * 3f64.sqrt());
}

/// Parses a csv file into rows of fields (header skipped).
fn csv(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|s| s.trim().to_string()).collect())
        .collect()
}

#[test]
fn stream_features_reproject_to_the_noise_level() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig::new(OutputFormat::Stream);
    cfg.duration_s = Some(3.0);
    cfg.features.max_per_cam = 40;
    let rep = simulate(&cfg, dir.path(), &|_, _| {}).unwrap();
    assert_eq!(rep.frames, 31);
    assert_eq!(rep.imu_rows, 1201);
    let out = dir.path();
    let rig = calib::load_kalibr(
        &out.join("kalibr_imucam_chain.yaml"),
        Some(&out.join("kalibr_imu_chain.yaml")),
    )
    .unwrap();
    assert_eq!(rig.imu.unwrap().rate_hz, 400.0);
    assert_eq!(rig.imu.unwrap().noise, ImuNoise::SIM_DEFAULT);
    let lms: HashMap<u64, Vector3<f64>> = csv(&out.join("landmarks.csv"))
        .iter()
        .map(|r| {
            (
                r[0].parse().unwrap(),
                Vector3::new(
                    r[1].parse().unwrap(),
                    r[2].parse().unwrap(),
                    r[3].parse().unwrap(),
                ),
            )
        })
        .collect();
    let gt: HashMap<i64, SE3<f64>> = csv(&out.join("state_groundtruth_estimate0/data.csv"))
        .iter()
        .map(|r| {
            let f: Vec<f64> = r[1..8].iter().map(|s| s.parse().unwrap()).collect();
            (
                r[0].parse().unwrap(),
                SE3::new(
                    SO3::from_wxyz(f[3], f[4], f[5], f[6]),
                    Vector3::new(f[0], f[1], f[2]),
                ),
            )
        })
        .collect();
    assert_eq!(gt.len(), 31);
    let mut ids_per_cam = Vec::new();
    for (ci, cam) in rig.cameras.iter().enumerate() {
        let rows = csv(&out.join(format!("cam{ci}/features.csv")));
        let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0);
        let mut per_frame: HashMap<i64, usize> = HashMap::new();
        let mut ids = std::collections::HashSet::new();
        for r in &rows {
            let t: i64 = r[0].parse().unwrap();
            let id: u64 = r[1].parse().unwrap();
            let uv = Vector2::new(r[2].parse::<f64>().unwrap(), r[3].parse().unwrap());
            let t_w_c = gt[&t] * cam.t_i_c;
            let pred = cam.camera.project(&t_w_c.inverse().act(&lms[&id])).unwrap();
            let e = (uv - pred).norm_squared();
            sum += e;
            max = max.max(e.sqrt());
            n += 1;
            *per_frame.entry(t).or_default() += 1;
            ids.insert(id);
        }
        let rms = (sum / (2.0 * n as f64)).sqrt();
        assert!((rms - 1.0).abs() < 0.1, "cam{ci}: per-axis rms {rms} px");
        assert!(max < 6.0, "cam{ci}: max {max} px");
        assert_eq!(per_frame.len(), 31);
        assert!(
            per_frame.values().all(|&k| k <= 40) && per_frame.values().sum::<usize>() > 31 * 30
        );
        ids_per_cam.push(ids);
    }
    // The datasets reader streams it: 31 feature frames and 1201 IMU rows.
    let ds = datasets::Dataset::open(out).unwrap();
    let (mut nf, mut ni) = (0, 0);
    for m in ds.measurements().unwrap() {
        match m.unwrap() {
            measurement::Measurement::Features(f) => {
                assert_eq!(f.cams.len(), 2);
                nf += 1;
            }
            measurement::Measurement::Imu(_) => ni += 1,
            measurement::Measurement::Images(_) => panic!("a stream has no images"),
        }
    }
    assert_eq!((nf, ni), (31, 1201));
    // Stereo: many landmarks are seen by both cameras under the same id.
    let shared = ids_per_cam[0].intersection(&ids_per_cam[1]).count();
    assert!(shared > 20, "shared ids {shared}");
}

#[test]
fn stereo_rendering_is_geometrically_consistent() {
    let rig = small_rig(2.0);
    let spline = flight_spline(12.0);
    let path: Vec<Vector3<f64>> = (0..120)
        .map(|k| spline.pose(T0 + k * 100_000_000).t)
        .collect();
    let scene = room_around(&path, 1.3, 3);
    let (c0, c1) = (&rig.cameras[0], &rig.cameras[1]);
    let lut0 = CameraLut::new(&c0.camera, c0.width as usize, c0.height as usize);
    let lut1 = CameraLut::new(&c1.camera, c1.width as usize, c1.height as usize);
    let shot = Shot {
        exposure: 1.0,
        noise_std: 0.0,
        noise_seed: 0,
    };
    let (mut agree, mut tested, mut diffs) = (0, 0, Vec::new());
    for t in [T0 + 4_000_000_000, T0 + 9_000_000_000] {
        let pose = spline.pose(t);
        let (p0, p1) = (pose * c0.t_i_c, pose * c1.t_i_c);
        let depth = render_depth(&scene, &lut0, &p0);
        let mut img0 = vec![0u8; lut0.width * lut0.height];
        let mut img1 = vec![0u8; lut1.width * lut1.height];
        render(&scene, &lut0, &p0, &shot, &mut img0);
        render(&scene, &lut1, &p1, &shot, &mut img1);
        for y in (8..lut0.height - 8).step_by(7) {
            for x in (8..lut0.width - 8).step_by(7) {
                let d = depth[y * lut0.width + x];
                let Some(b) = lut0.bearing(x, y) else {
                    continue;
                };
                let b: Vector3<f64> = b.cast();
                let x_w = p0.act(&(b * d as f64));
                let Some(uv) = c1.camera.project(&p1.inverse().act(&x_w)) else {
                    continue;
                };
                if !(uv.x >= 1.0
                    && uv.y >= 1.0
                    && uv.x < lut1.width as f64 - 2.0
                    && uv.y < lut1.height as f64 - 2.0)
                {
                    continue;
                }
                tested += 1;
                // The same surface point is hit from cam1 (unless occluded).
                let o1: V3 = p1.t.cast();
                let dir = x_w - p1.t;
                let hit = scene.raycast(&o1, &dir.normalize().cast()).unwrap();
                if (hit.t as f64 - dir.norm()).abs() < 2e-3 + 1e-3 * dir.norm() {
                    agree += 1;
                    // Same intensity (bilinear sample of cam1 at the projection).
                    let (ix, iy) = (uv.x.floor() as usize, uv.y.floor() as usize);
                    let (fx, fy) = (uv.x - ix as f64, uv.y - iy as f64);
                    let g = |x: usize, y: usize| img1[y * lut1.width + x] as f64;
                    let v1 = g(ix, iy) * (1.0 - fx) * (1.0 - fy)
                        + g(ix + 1, iy) * fx * (1.0 - fy)
                        + g(ix, iy + 1) * (1.0 - fx) * fy
                        + g(ix + 1, iy + 1) * fx * fy;
                    diffs.push((v1 - img0[y * lut0.width + x] as f64).abs());
                }
            }
        }
    }
    assert!(tested > 500, "tested {tested}");
    assert!(
        agree as f64 > 0.9 * tested as f64,
        "{agree} of {tested} points agree"
    );
    diffs.sort_by(f64::total_cmp);
    let median = diffs[diffs.len() / 2];
    assert!(median < 6.0, "median intensity difference {median}");
}

/// Fraction of 7×7 windows (on an 8-px grid) whose Shi–Tomasi score (smaller eigenvalue of
/// the mean structure tensor) exceeds `thr` (grey levels² / px²).
fn corner_fraction(img: &[f32], w: usize, h: usize, thr: f32) -> f32 {
    let (mut good, mut all) = (0, 0);
    for cy in (4..h.saturating_sub(4)).step_by(8) {
        for cx in (4..w.saturating_sub(4)).step_by(8) {
            let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
            for y in cy - 3..=cy + 3 {
                for x in cx - 3..=cx + 3 {
                    let gx = 0.5 * (img[y * w + x + 1] - img[y * w + x - 1]);
                    let gy = 0.5 * (img[(y + 1) * w + x] - img[(y - 1) * w + x]);
                    a += gx * gx;
                    b += gx * gy;
                    c += gy * gy;
                }
            }
            let (a, b, c) = (a / 49.0, b / 49.0, c / 49.0);
            let lmin = 0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt());
            all += 1;
            if lmin > thr {
                good += 1;
            }
        }
    }
    good as f32 / all.max(1) as f32
}

#[test]
fn rendered_images_have_corners_at_every_pyramid_level() {
    let rig = euroc_rig(20.0, 200.0, EUROC_NOISE);
    let spline = flight_spline(12.0);
    let path: Vec<Vector3<f64>> = (0..120)
        .map(|k| spline.pose(T0 + k * 100_000_000).t)
        .collect();
    let scene = room_around(&path, 1.3, 1);
    let c = &rig.cameras[0];
    let lut = CameraLut::new(&c.camera, 752, 480);
    let mut img = vec![0u8; 752 * 480];
    let shot = Shot {
        exposure: 1.0,
        noise_std: 0.0,
        noise_seed: 0,
    };
    render(
        &scene,
        &lut,
        &(spline.pose(T0 + 6_000_000_000) * c.t_i_c),
        &shot,
        &mut img,
    );
    let mut level: Vec<f32> = img.iter().map(|&v| v as f32).collect();
    let (mut w, mut h) = (752, 480);
    for l in 0..4 {
        let f = corner_fraction(&level, w, h, 4.0);
        let need = if l == 0 { 0.25 } else { 0.5 };
        assert!(f > need, "level {l}: only {f} of the windows have corners");
        // 2×2 box downsampling.
        let (w2, h2) = (w / 2, h / 2);
        level = (0..w2 * h2)
            .map(|i| {
                let (x, y) = (2 * (i % w2), 2 * (i / w2));
                0.25 * (level[y * w + x]
                    + level[y * w + x + 1]
                    + level[(y + 1) * w + x]
                    + level[(y + 1) * w + x + 1])
            })
            .collect();
        (w, h) = (w2, h2);
    }
    // A flat image has none (the statistic can fail).
    assert_eq!(corner_fraction(&vec![100.0; 64 * 64], 64, 64, 4.0), 0.0);
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn euroc_output_is_deterministic_and_reads_back() {
    let rig = small_rig(4.0);
    let mut cfg = SimConfig::new(OutputFormat::Euroc);
    cfg.duration_s = Some(0.25);
    cfg.rig = Some(rig.clone());
    cfg.seed = 11;
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let ra = simulate(&cfg, a.path(), &|_, _| {}).unwrap();
    simulate(&cfg, b.path(), &|_, _| {}).unwrap();
    assert_eq!(ra.frames, 6);
    assert_eq!(ra.images, 12);
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.len(), fb.len());
    assert!(fa == fb, "two runs with the same seed differ");
    // Another seed changes the images.
    cfg.seed = 12;
    let c = tempfile::tempdir().unwrap();
    simulate(&cfg, c.path(), &|_, _| {}).unwrap();
    assert!(files(c.path()) != fa);

    // sensor.yaml files reproduce the true calibration.
    let mav = a.path().join("mav0");
    let back = calib::load_euroc_sensor_yaml(
        &[&mav.join("cam0/sensor.yaml"), &mav.join("cam1/sensor.yaml")],
        Some(&mav.join("imu0/sensor.yaml")),
    )
    .unwrap();
    for (x, y) in back.cameras.iter().zip(&rig.cameras) {
        assert_eq!((x.width, x.height), (y.width, y.height));
        for (p, q) in x.camera.params().iter().zip(y.camera.params()) {
            assert!((p - q).abs() < 1e-12);
        }
        assert!((x.t_i_c.inverse() * y.t_i_c).log().norm() < 1e-9);
    }
    assert_eq!(back.imu.unwrap().noise, EUROC_NOISE);
    assert_eq!(back.imu.unwrap().rate_hz, 200.0);

    // The datasets reader streams it: 6 stereo frames, 51 IMU rows, in time order.
    let ds = datasets::Dataset::open(a.path()).unwrap();
    let (mut frames, mut imu, mut last) = (0, 0, i64::MIN);
    for m in ds.measurements().unwrap() {
        let m = m.unwrap();
        assert!(m.t_ns() >= last);
        last = m.t_ns();
        match m {
            measurement::Measurement::Imu(_) => imu += 1,
            measurement::Measurement::Images(f) => {
                assert_eq!(f.images.len(), 2);
                assert_eq!((f.images[0].width, f.images[0].height), (188, 120));
                frames += 1;
            }
            measurement::Measurement::Features(_) => panic!("no features in an image dataset"),
        }
    }
    assert_eq!((frames, imu), (6, 51));
}

/// IMU samples and image frames of a dataset, in stream order.
fn stream_of(path: &Path) -> Vec<measurement::Measurement> {
    let ds = datasets::Dataset::open(path).unwrap();
    let mut it = ds.measurements().unwrap();
    let v: Vec<_> = it.by_ref().map(Result::unwrap).collect();
    assert!(it.fault_counts().is_empty(), "{:?}", it.warnings());
    v
}

#[test]
fn mcap_output_is_the_euroc_recording_as_a_ros2_bag() {
    use measurement::Measurement;
    let rig = small_rig(4.0);
    let mut cfg = SimConfig::new(OutputFormat::Euroc);
    cfg.duration_s = Some(1.0);
    cfg.rig = Some(rig.clone());
    cfg.seed = 5;
    let d = tempfile::tempdir().unwrap();
    let (euroc, bag) = (d.path().join("euroc"), d.path().join("bag"));
    simulate(&cfg, &euroc, &|_, _| {}).unwrap();
    cfg.format = OutputFormat::Mcap;
    let r = simulate(&cfg, &bag, &|_, _| {}).unwrap();
    assert_eq!((r.frames, r.images, r.imu_rows), (21, 42, 201));

    // rosbag2 folder: one .mcap, metadata.yaml, calibration and ground truth beside it
    let file = bag.join("bag_0.mcap");
    for f in [
        "bag_0.mcap",
        "metadata.yaml",
        datasets::MCAP_CALIB_FILE,
        datasets::MCAP_IMU_CALIB_FILE,
        datasets::MCAP_GROUND_TRUTH_FILE,
    ] {
        assert!(bag.join(f).is_file(), "{f} missing");
    }
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
    assert!(meta.contains("storage_identifier: mcap") && meta.contains("message_count: 243"));
    assert!(meta.contains("name: /cam1/image_raw\n        type: sensor_msgs/msg/Image"));
    // the same ground truth as the EuRoC folder
    assert_eq!(
        std::fs::read(bag.join(datasets::MCAP_GROUND_TRUTH_FILE)).unwrap(),
        std::fs::read(euroc.join("mav0/state_groundtruth_estimate0/data.csv")).unwrap()
    );

    // The container as a ROS 2 recorder writes it: ros2 profile, ros2msg schemas, CDR, zstd
    // chunks with indexes and statistics, log time = publish time = header.stamp, time order.
    let bytes = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!((stats.message_count, stats.channel_count), (243, 3));
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    let mut topics: Vec<(String, String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().unwrap();
            (
                c.topic.clone(),
                s.name.clone(),
                s.encoding.clone(),
                c.message_encoding.clone(),
            )
        })
        .collect();
    topics.sort();
    let t = |a: &str, b: &str| (a.into(), b.into(), "ros2msg".into(), "cdr".into());
    assert_eq!(
        topics,
        [
            t("/cam0/image_raw", "sensor_msgs/msg/Image"),
            t("/cam1/image_raw", "sensor_msgs/msg/Image"),
            t("/imu0", "sensor_msgs/msg/Imu"),
        ]
    );
    let mut last = 0u64;
    let mut counts: HashMap<String, usize> = HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time >= last, "messages out of time order");
        last = m.log_time;
        assert_eq!(m.publish_time, m.log_time);
        // CDR little endian, then header.stamp (sec, nanosec)
        assert_eq!(&m.data[..4], &[0, 1, 0, 0]);
        let sec = i32::from_le_bytes(m.data[4..8].try_into().unwrap()) as i64;
        let nsec = u32::from_le_bytes(m.data[8..12].try_into().unwrap()) as i64;
        assert_eq!((sec * 1_000_000_000 + nsec) as u64, m.log_time);
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(counts["/cam0/image_raw"], 21);
    assert_eq!(counts["/cam1/image_raw"], 21);
    assert_eq!(counts["/imu0"], 201);

    // The reader finds the calibration and the ground truth, from the folder or the file.
    for p in [&bag, &file] {
        let ds = datasets::Dataset::open(p).unwrap();
        let i = ds.info();
        assert_eq!(i.format, datasets::Format::Mcap);
        assert_eq!(i.root, file);
        assert_eq!(
            (i.frames.count, i.imu.as_ref().unwrap().samples.count),
            (21, 201)
        );
        assert_eq!(i.image_size(), Some((188, 120)));
        let back = i.rig.as_ref().expect("calibration beside the .mcap");
        assert_eq!(i.calib_files.len(), 2);
        assert_eq!(back.cameras.len(), 2);
        for (x, y) in back.cameras.iter().zip(&rig.cameras) {
            assert_eq!((x.width, x.height), (y.width, y.height));
            for (p, q) in x.camera.params().iter().zip(y.camera.params()) {
                assert!((p - q).abs() < 1e-12);
            }
            assert!((x.t_i_c.inverse() * y.t_i_c).log().norm() < 1e-9);
        }
        assert_eq!(back.imu.unwrap().noise, EUROC_NOISE);
        assert_eq!(
            i.ground_truth.as_deref(),
            Some(bag.join(datasets::MCAP_GROUND_TRUTH_FILE).as_path())
        );
    }
    let report = datasets::validate(&bag, &datasets::OpenOptions::default());
    assert!(
        report.usable() && report.faults.is_empty(),
        "{:?}",
        report.errors
    );

    // The stream is the EuRoC folder's: same stamps and order, identical pixels, IMU equal up
    // to the csv's 9 decimals.
    let (a, b) = (stream_of(&euroc), stream_of(&bag));
    assert_eq!(a.len(), 21 + 201);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.t_ns(), y.t_ns());
        match (x, y) {
            (Measurement::Imu(x), Measurement::Imu(y)) => {
                assert!((x.gyro - y.gyro).amax() < 1e-9 && (x.accel - y.accel).amax() < 1e-9);
            }
            (Measurement::Images(x), Measurement::Images(y)) => {
                assert_eq!(x.images.len(), 2);
                assert!(x.images == y.images, "pixels differ at {}", x.t_ns);
            }
            _ => panic!("different measurement kinds at {}", x.t_ns()),
        }
    }
}

#[test]
fn kitti_output_has_the_layout() {
    let mut rig = crate::rigs::kitti_rig(10.0, 100.0, EUROC_NOISE);
    for c in &mut rig.cameras {
        let mut p = c.camera.params();
        for v in &mut p[..4] {
            *v /= 8.0;
        }
        c.camera = Camera::from_params(c.camera.kind(), &p).unwrap();
        c.width /= 8;
        c.height /= 8;
    }
    let mut cfg = SimConfig::new(OutputFormat::Kitti);
    cfg.duration_s = Some(0.3);
    cfg.rig = Some(rig);
    let d = tempfile::tempdir().unwrap();
    let r = simulate(&cfg, d.path(), &|_, _| {}).unwrap();
    assert_eq!(r.frames, 4);
    let seq = d.path().join("sequences/00");
    assert!(seq.join("image_1/000003.png").exists());
    let calib = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
    let p1: Vec<f64> = calib.lines().nth(1).unwrap()[4..]
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    // P1[0][3] = −f·b.
    assert!((p1[3] + 718.856 / 8.0 * crate::rigs::KITTI_BASELINE).abs() < 1e-6);
    let ds = datasets::Dataset::open(d.path()).unwrap();
    assert_eq!(ds.info().cameras.len(), 2);
    // First pose is the identity, the car drives forward along the camera z axis.
    let poses = std::fs::read_to_string(d.path().join("poses/00.txt")).unwrap();
    let last: Vec<f64> = poses
        .lines()
        .last()
        .unwrap()
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    assert!(last[11] > 2.0 && last[3].abs() < 0.2, "{last:?}");
}

#[test]
fn a_file_trajectory_is_followed_to_the_millimetre() {
    let d = tempfile::tempdir().unwrap();
    let tum = d.path().join("traj.tum");
    let rig = euroc_rig(20.0, 200.0, EUROC_NOISE);
    let s = paths::room_flight(T0, 6.0, 2, &rig.cameras[0].t_i_c);
    let traj = trajectory::Trajectory::from_poses(
        s.iter()
            .map(|&(t_ns, pose)| trajectory::StampedPose { t_ns, pose })
            .collect(),
    );
    trajectory::write_tum(&tum, &traj).unwrap();
    let mut cfg = SimConfig::new(OutputFormat::Stream);
    cfg.trajectory = Some(tum);
    cfg.features.max_per_cam = 10;
    let out = d.path().join("out");
    let r = simulate(&cfg, &out, &|_, _| {}).unwrap();
    assert!(r.fit.pos_max < 3e-3 && r.fit.rot_max < 1e-3, "{:?}", r.fit);
    assert!((r.duration_s - 8.0).abs() < 0.01, "{}", r.duration_s);
    // Bad input is an error naming the file.
    let bad = d.path().join("bad.tum");
    std::fs::write(&bad, "0 1 2 3 0 0 0 1\nx y\n").unwrap();
    cfg.trajectory = Some(bad);
    let e = simulate(&cfg, &out, &|_, _| {}).unwrap_err().to_string();
    assert!(e.contains("bad.tum"), "{e}");
}

#[test]
fn trajectory_gaps_and_jumps_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let rig = euroc_rig(20.0, 200.0, EUROC_NOISE);
    let s = paths::room_flight(T0, 4.0, 2, &rig.cameras[0].t_i_c);
    let poses: Vec<trajectory::StampedPose> = s
        .iter()
        .map(|&(t_ns, pose)| trajectory::StampedPose { t_ns, pose })
        .collect();
    let k = poses.len() / 2;
    let out = d.path().join("out");
    // each damage applies to every pose from k on; the error names the line of pose k
    type Damage = fn(&mut trajectory::StampedPose);
    let cases: [(&str, &str, Damage); 3] = [
        ("gap", "time gap of 5.050 s", |p| p.t_ns += 5_000_000_000),
        ("jump", "position jumps", |p| p.pose.t.x += 50.0),
        ("flip", "orientation jumps 1", |p| {
            p.pose.r = SO3::exp(&Vector3::new(0.0, 0.0, std::f64::consts::PI)) * p.pose.r
        }),
    ];
    for (name, needle, damage) in cases {
        let mut bad = poses.clone();
        bad[k..].iter_mut().for_each(damage);
        let tum = d.path().join(format!("{name}.tum"));
        trajectory::write_tum(&tum, &trajectory::Trajectory::from_poses(bad)).unwrap();
        let text = std::fs::read_to_string(&tum).unwrap();
        let comments = text.lines().take_while(|l| l.starts_with('#')).count();
        let mut cfg = SimConfig::new(OutputFormat::Stream);
        cfg.trajectory = Some(tum.clone());
        let e = simulate(&cfg, &out, &|_, _| {}).unwrap_err().to_string();
        let at = format!("{name}.tum:{}: t = ", comments + k + 1);
        assert!(e.contains(&at) && e.contains(needle), "{e}");
    }
}
