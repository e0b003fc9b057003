//! Readers on the real excerpts in ../shared/data, MCAP write → read, and every bad-input case
//! on broken copies in temporary folders.

use datasets::{
    Dataset, DatasetError, FaultKind, Format, Measurement, OpenOptions, Ros2McapWriter, TopicKind,
    detect_format, validate,
};
use measurement::{GrayImage, ImageFrame, ImuSample, Pixels};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// A path under ../shared/data; `None` (test skipped) only when that folder is absent on this
/// machine and `ROOTVIO_REQUIRE_DATA` is unset. A missing excerpt is a failure, not a skip.
#[track_caller]
fn shared(rel: &str) -> Option<PathBuf> {
    shared_data::path(rel)
}

fn collect(ds: &Dataset) -> (Vec<Measurement>, datasets::Measurements) {
    let mut it = ds.measurements().unwrap();
    let mut v = Vec::new();
    for m in it.by_ref() {
        v.push(m.unwrap());
    }
    (v, it)
}

/// The IMU samples and the image frames of a measurement list, each in stream order.
fn imus_and_frames(v: &[Measurement]) -> (Vec<&ImuSample>, Vec<&ImageFrame>) {
    let imus = v
        .iter()
        .filter_map(|m| match m {
            Measurement::Imu(s) => Some(s),
            _ => None,
        })
        .collect();
    let frames = v
        .iter()
        .filter_map(|m| match m {
            Measurement::Images(f) => Some(f),
            _ => None,
        })
        .collect();
    (imus, frames)
}

fn assert_sorted(v: &[Measurement]) {
    for w in v.windows(2) {
        assert!(
            w[0].t_ns() <= w[1].t_ns(),
            "out of order: {} then {}",
            w[0].t_ns(),
            w[1].t_ns()
        );
    }
}

fn err_of(r: Result<Dataset, DatasetError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

// ------------------------------------------------------------------ EuRoC

#[test]
fn euroc_micro_excerpt() {
    let Some(root) = shared("euroc_V1_01_easy_micro") else {
        return;
    };
    assert_eq!(detect_format(&root).unwrap(), Format::Euroc);
    let ds = Dataset::open(&root).unwrap();
    let i = ds.info();
    assert_eq!(i.format, Format::Euroc);
    assert_eq!(i.camera_count(), 2);
    assert_eq!(i.frames.count, 46);
    assert_eq!(i.frames.first_ns, 1403715273262142976);
    assert_eq!(i.frames.last_ns, 1403715275512143104);
    assert_eq!(i.image_size(), Some((752, 480)));
    let imu = i.imu.as_ref().unwrap();
    assert_eq!(imu.samples.count, 451);
    assert_eq!(
        (imu.samples.first_ns, imu.samples.last_ns),
        (1403715273262142976, 1403715275512143104)
    );
    assert!((i.imu_rate_hz().unwrap() - 200.0).abs() < 0.1);
    assert!((i.camera_rate_hz().unwrap() - 20.0).abs() < 0.1);
    assert!((i.duration_s() - 2.25).abs() < 1e-6);
    assert!(
        i.ground_truth
            .as_ref()
            .unwrap()
            .ends_with("state_groundtruth_estimate0/data.csv")
    );
    assert!(ds.faults().is_empty());
    // calibration from sensor.yaml
    let rig = i.rig.as_ref().unwrap();
    assert_eq!(rig.cameras.len(), 2);
    let c0 = &rig.cameras[0];
    assert_eq!((c0.width, c0.height), (752, 480));
    assert_eq!(
        c0.camera.params(),
        shared_data::cameras::EUROC_CAM0_RADTAN.params
    );
    assert!(
        (c0.t_i_c.t - Vector3::new(-0.0216401454975, -0.064676986768, 0.00981073058949)).norm()
            < 1e-12
    );
    let n = rig.imu.as_ref().unwrap().noise;
    assert_eq!(
        (n.gyro_noise_density, n.accel_random_walk),
        (1.6968e-04, 3.0e-3)
    );
    // the stream
    let (v, it) = collect(&ds);
    assert_sorted(&v);
    let (imus, frames) = imus_and_frames(&v);
    assert_eq!((imus.len(), frames.len()), (451, 46));
    assert_eq!(imus[0].t_ns, 1403715273262142976);
    assert_eq!(
        imus[0].gyro,
        Vector3::new(
            -0.0020943951023931952,
            0.017453292519943295,
            0.07749261878854824
        )
    );
    assert_eq!(
        imus[0].accel,
        Vector3::new(
            9.087_495_666_666_666,
            0.13075533333333333,
            -3.693_838_166_666_666
        )
    );
    assert_eq!(frames[1].t_ns, 1403715273312143104);
    // the IMU sample at a frame's stamp comes first
    assert!(matches!(v[0], Measurement::Imu(_)) && matches!(v[1], Measurement::Images(_)));
    for f in &frames {
        assert_eq!(f.images.len(), 2);
        for img in &f.images {
            assert_eq!((img.width, img.height), (752, 480));
            assert!(matches!(&img.pixels, Pixels::U8(d) if d.len() == 752 * 480));
        }
    }
    assert!(it.fault_counts().is_empty());
    let r = validate(&root, &OpenOptions::default());
    assert!(r.usable() && r.faults.is_empty(), "{:?}", r.errors);
}

/// A small EuRoC folder: the first `n` frames of the excerpt with their IMU rows, and the
/// original sensor.yaml files.
fn euroc_copy(n: usize) -> Option<(tempfile::TempDir, PathBuf)> {
    let src = shared("euroc_V1_01_easy_micro")?.join("mav0");
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("mav0");
    let mut t_last = 0i64;
    for cam in ["cam0", "cam1"] {
        std::fs::create_dir_all(m.join(cam).join("data")).unwrap();
        std::fs::copy(
            src.join(cam).join("sensor.yaml"),
            m.join(cam).join("sensor.yaml"),
        )
        .unwrap();
        let csv = std::fs::read_to_string(src.join(cam).join("data.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().take(n + 1).collect();
        for l in &lines[1..] {
            let (t, f) = l.split_once(',').unwrap();
            t_last = t.parse().unwrap();
            std::fs::copy(
                src.join(cam).join("data").join(f),
                m.join(cam).join("data").join(f),
            )
            .unwrap();
        }
        std::fs::write(m.join(cam).join("data.csv"), lines.join("\n") + "\n").unwrap();
    }
    std::fs::create_dir_all(m.join("imu0")).unwrap();
    std::fs::copy(src.join("imu0/sensor.yaml"), m.join("imu0/sensor.yaml")).unwrap();
    let imu = std::fs::read_to_string(src.join("imu0/data.csv")).unwrap();
    let rows: Vec<&str> = imu
        .lines()
        .filter(|l| {
            l.starts_with('#') || l.split(',').next().unwrap().parse::<i64>().unwrap() <= t_last
        })
        .collect();
    std::fs::write(m.join("imu0/data.csv"), rows.join("\n") + "\n").unwrap();
    Some((d, m))
}

fn edit(path: &Path, f: impl FnOnce(&mut Vec<String>)) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    f(&mut lines);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

fn image_of(m: &Path, cam: &str, row: usize) -> PathBuf {
    let csv = std::fs::read_to_string(m.join(cam).join("data.csv")).unwrap();
    let name = csv
        .lines()
        .nth(row)
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .to_string();
    m.join(cam).join("data").join(name)
}

fn write_png(path: &Path, w: u32, h: u32) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(&vec![7u8; (w * h) as usize]).unwrap();
}

#[test]
fn euroc_missing_files() {
    let Some((_d, m)) = euroc_copy(3) else { return };
    assert_eq!(Dataset::open(&m).unwrap().info().frames.count, 3);
    // a missing image: the frame is dropped and counted
    std::fs::remove_file(image_of(&m, "cam1", 2)).unwrap();
    let ds = Dataset::open(m.parent().unwrap()).unwrap();
    assert_eq!(ds.info().frames.count, 2);
    assert_eq!(ds.faults().count(FaultKind::UnreadableImage), 1);
    let w = ds.faults().first()[0].error.to_string();
    assert!(
        w.contains("cam1/data.csv:3: image") && w.contains("does not exist"),
        "{w}"
    );
    let r = validate(&m, &OpenOptions::default());
    assert!(r.usable());
    // counted once: as the missing image, not again as a frame without a stereo partner
    assert_eq!(r.faults.count(FaultKind::UnreadableImage), 1);
    assert_eq!(r.faults.count(FaultKind::UnpairedFrame), 0);
    // missing IMU csv in an imu0 folder, missing camera csv, missing calibration
    std::fs::rename(m.join("imu0/data.csv"), m.join("imu0/x.csv")).unwrap();
    let e = err_of(Dataset::open(&m));
    assert!(e.contains("imu0/data.csv: missing"), "{e}");
    std::fs::rename(m.join("imu0/x.csv"), m.join("imu0/data.csv")).unwrap();
    std::fs::remove_file(m.join("cam1/sensor.yaml")).unwrap();
    let e = err_of(Dataset::open(&m));
    assert!(e.contains("cam1/sensor.yaml: missing"), "{e}");
    std::fs::remove_file(m.join("cam1/data.csv")).unwrap();
    let e = err_of(Dataset::open(&m));
    assert!(
        e.contains("cam1/data.csv: ") && e.contains("No such file"),
        "{e}"
    );
}

/// Misleading messages (issue 16 item 7): a data.csv that is a folder, times in seconds.
#[test]
fn euroc_csv_folder_and_seconds_are_named() {
    const HINT: &str = "time stamps look like seconds; EuRoC csv files use integer nanoseconds";
    for csv in ["cam0/data.csv", "imu0/data.csv"] {
        let Some((d, m)) = euroc_copy(3) else { return };
        std::fs::remove_file(m.join(csv)).unwrap();
        std::fs::create_dir(m.join(csv)).unwrap();
        for path in [d.path(), m.as_path()] {
            let e = err_of(Dataset::open(path));
            assert!(
                e.contains(&format!("{csv}: is a directory, not a file")),
                "{e}"
            );
        }
    }
    // seconds with a decimal point: refused on the first row, in every csv
    let Some((_d, m)) = euroc_copy(3) else { return };
    for csv in ["cam0/data.csv", "imu0/data.csv"] {
        edit(&m.join(csv), |l| {
            let t: i64 = l[1].split(',').next().unwrap().parse().unwrap();
            l[1] = l[1].replacen(&t.to_string(), &format!("{:.6}", t as f64 * 1e-9), 1);
        });
        let e = err_of(Dataset::open(&m));
        assert!(
            e.contains(&format!("{csv}:2: time stamp '14")) && e.contains(HINT),
            "{e}"
        );
        edit(&m.join(csv), |l| {
            l.remove(1);
        });
    }
    // whole seconds: rows collide; an error with the hint (not dropped rows)
    for csv in ["cam0/data.csv", "cam1/data.csv", "imu0/data.csv"] {
        edit(&m.join(csv), |l| {
            for (i, row) in l.iter_mut().enumerate().skip(1) {
                let rest = row.split_once(',').unwrap().1.to_string();
                *row = format!("{},{rest}", 1 + i / 3);
            }
        });
    }
    let e = err_of(Dataset::open(&m));
    assert!(
        e.contains("cam0/data.csv:3: duplicate frame time stamp 1") && e.contains(HINT),
        "{e}"
    );
    let r = validate(&m, &OpenOptions::default());
    let msgs: Vec<String> = r.errors.iter().map(|e| e.to_string()).collect();
    assert!(
        msgs.iter()
            .any(|e| e.contains("imu0/data.csv:3: duplicate IMU time stamp 1") && e.contains(HINT)),
        "{msgs:?}"
    );
    assert_eq!(r.faults.count(FaultKind::DuplicateImuStamp), 0);
}

#[test]
fn euroc_bad_csv_lines() {
    let Some((_d, m)) = euroc_copy(3) else { return };
    let imu = m.join("imu0/data.csv");
    edit(&imu, |l| {
        let mut f: Vec<String> = l[3].split(',').map(String::from).collect();
        f[1] = "nan".into();
        l[3] = f.join(",");
        l[5] = l[4].clone(); // duplicate stamp (recoverable)
        l[8] = "1403715273,1,2".into(); // malformed
    });
    // the NaN row and the duplicate are recoverable (dropped, counted); the malformed line is not
    let e = err_of(Dataset::open(&m));
    assert!(
        e.contains("imu0/data.csv:9: expected 7 fields, found 3"),
        "{e}"
    );
    let r = validate(&m, &OpenOptions::default());
    let msgs: Vec<String> = r.errors.iter().map(|e| e.to_string()).collect();
    assert_eq!(msgs.len(), 1, "{msgs:?}");
    assert_eq!(r.faults.count(FaultKind::DuplicateImuStamp), 1);
    assert_eq!(r.faults.count(FaultKind::ImuNonfinite), 1);
    assert!(
        r.faults.first()[0]
            .error
            .to_string()
            .contains("imu0/data.csv:4: w_x is not finite"),
        "{:?}",
        r.faults.first()
    );
    // one camera stamp out of order: a clock step back, the row dropped and counted
    let Some((_d2, m)) = euroc_copy(3) else {
        return;
    };
    edit(&m.join("cam0/data.csv"), |l| l.swap(1, 2));
    let ds = Dataset::open(&m).unwrap();
    assert_eq!(ds.faults().count(FaultKind::TimeBackwards), 1);
    // camera stamps out of order in many places: an error
    let Some((_d4, m)) = euroc_copy(20) else {
        return;
    };
    edit(&m.join("cam0/data.csv"), |l| {
        for k in [1, 5, 9, 13] {
            l.swap(k, k + 1);
        }
    });
    let e = err_of(Dataset::open(&m));
    assert!(
        e.contains("cam0/data.csv:3: frame time stamps not sorted"),
        "{e}"
    );
    // a truncated last IMU line
    let Some((_d3, m)) = euroc_copy(3) else {
        return;
    };
    let imu = m.join("imu0/data.csv");
    let text = std::fs::read_to_string(&imu).unwrap();
    std::fs::write(&imu, &text[..text.len() - 40]).unwrap();
    let e = err_of(Dataset::open(&m));
    assert!(e.contains("truncated line"), "{e}");
}

#[test]
fn euroc_duplicate_imu_stamp_is_skipped_while_streaming() {
    let Some((_d, m)) = euroc_copy(2) else { return };
    edit(&m.join("imu0/data.csv"), |l| {
        let dup = l[2].clone();
        l.insert(3, dup);
    });
    let ds = Dataset::open(&m).unwrap();
    // counted once, by the stream that drops the row (not also by the scan at open)
    assert_eq!(ds.faults().count(FaultKind::DuplicateImuStamp), 0);
    let (v, it) = collect(&ds);
    let n_imu = v
        .iter()
        .filter(|m| matches!(m, Measurement::Imu(_)))
        .count();
    assert_eq!(n_imu, ds.info().imu.as_ref().unwrap().samples.count);
    assert_eq!(it.fault_counts()[&FaultKind::DuplicateImuStamp], 1);
    assert!(
        it.warnings()[0].contains("imu0/data.csv:4: duplicate IMU time stamp"),
        "{:?}",
        it.warnings()
    );
}

#[test]
fn euroc_wrong_size_and_corrupt_images() {
    let Some((_d, m)) = euroc_copy(3) else { return };
    // the last image checked at open
    write_png(&image_of(&m, "cam0", 3), 64, 48);
    let e = err_of(Dataset::open(&m));
    assert!(
        e.contains("image is 64x48, the calibration says 752x480"),
        "{e}"
    );
    // a middle image: found while streaming, the stream ends with the error
    let Some((_d, m)) = euroc_copy(3) else { return };
    let bad = image_of(&m, "cam1", 2);
    write_png(&bad, 64, 48);
    let ds = Dataset::open(&m).unwrap();
    let errs: Vec<String> = ds
        .measurements()
        .unwrap()
        .filter_map(|r| r.err())
        .map(|e| e.to_string())
        .collect();
    assert_eq!(errs.len(), 1);
    assert!(
        errs[0].contains(&bad.display().to_string())
            && errs[0].contains("image is 64x48, expected 752x480"),
        "{errs:?}"
    );
    let r = validate(&m, &OpenOptions::default());
    assert!(!r.usable() && r.errors[0].to_string().contains("64x48"));
    // a corrupt middle image: its frame is skipped and counted, the run goes on
    let Some((_d, m)) = euroc_copy(3) else { return };
    std::fs::write(image_of(&m, "cam0", 2), b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    let ds = Dataset::open(&m).unwrap();
    let (v, it) = collect(&ds);
    assert_eq!(
        v.iter()
            .filter(|m| matches!(m, Measurement::Images(_)))
            .count(),
        2
    );
    assert_eq!(it.fault_counts()[&FaultKind::UnreadableImage], 1);
}

// ------------------------------------------------------------------ KITTI

#[test]
fn kitti_excerpt() {
    let Some(root) = shared("kitti_01_frames_000000-000050") else {
        return;
    };
    assert_eq!(detect_format(&root).unwrap(), Format::Kitti);
    let ds = Dataset::open(&root).unwrap();
    let i = ds.info();
    assert!(i.root.ends_with("sequences/01"));
    assert_eq!(i.camera_count(), 2);
    assert_eq!(i.frames.count, 51);
    assert_eq!((i.frames.first_ns, i.frames.last_ns), (0, 5_185_269_000));
    assert_eq!(i.image_size(), Some((1241, 376)));
    assert!(i.imu.is_none());
    assert!(i.ground_truth.as_ref().unwrap().ends_with("poses/01.txt"));
    let rig = i.rig.as_ref().unwrap();
    assert_eq!(rig.cameras.len(), 2);
    assert_eq!(
        &rig.cameras[0].camera.params()[..4],
        &[718.856, 718.856, 607.1928, 185.2157]
    );
    assert_eq!(rig.cameras[0].t_i_c.t, Vector3::zeros());
    // baseline: P1[0][3] = -fx * b
    let b = rig.cameras[1].t_i_c.t;
    assert!(
        (b.x - 386.1448 / 718.856).abs() < 1e-12 && b.y == 0.0 && b.z == 0.0,
        "{b:?}"
    );
    assert_eq!((rig.cameras[1].width, rig.cameras[1].height), (1241, 376));
    let (v, _) = collect(&ds);
    assert_eq!(v.len(), 51);
    assert_eq!(v[1].t_ns(), 103_759_500);
    let Measurement::Images(f) = &v[50] else {
        panic!("not an image frame")
    };
    assert_eq!(f.images.len(), 2);
    assert_eq!((f.images[1].width, f.images[1].height), (1241, 376));
    assert!(validate(&root, &OpenOptions::default()).usable());
}

fn kitti_copy(n: usize) -> Option<(tempfile::TempDir, PathBuf)> {
    let src = shared("kitti_01_frames_000000-000050")?;
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("sequences/01");
    for cam in ["image_0", "image_1"] {
        std::fs::create_dir_all(seq.join(cam)).unwrap();
        for i in 0..n {
            let f = format!("{i:06}.png");
            std::fs::copy(
                src.join("sequences/01").join(cam).join(&f),
                seq.join(cam).join(&f),
            )
            .unwrap();
        }
    }
    std::fs::copy(src.join("sequences/01/calib.txt"), seq.join("calib.txt")).unwrap();
    let times = std::fs::read_to_string(src.join("sequences/01/times.txt")).unwrap();
    std::fs::write(
        seq.join("times.txt"),
        times.lines().take(n).collect::<Vec<_>>().join("\n") + "\n",
    )
    .unwrap();
    std::fs::create_dir_all(d.path().join("poses")).unwrap();
    let poses = std::fs::read_to_string(src.join("poses/01.txt")).unwrap();
    std::fs::write(
        d.path().join("poses/01.txt"),
        poses.lines().take(n).collect::<Vec<_>>().join("\n") + "\n",
    )
    .unwrap();
    Some((d, seq))
}

#[test]
fn kitti_bad_input() {
    let Some((d, seq)) = kitti_copy(4) else {
        return;
    };
    assert_eq!(Dataset::open(d.path()).unwrap().info().frames.count, 4);
    assert!(validate(d.path(), &OpenOptions::default()).usable());
    // unsorted and duplicate times
    let times = seq.join("times.txt");
    edit(&times, |l| l[2] = l[1].clone());
    let e = err_of(Dataset::open(&seq));
    assert!(e.contains("times.txt:3: duplicate time"), "{e}");
    edit(&times, |l| l[2] = "1.0e-02".into());
    let e = err_of(Dataset::open(&seq));
    assert!(e.contains("times.txt:3: unsorted time 1.0e-02 s"), "{e}");
    edit(&times, |l| l[2] = "nan".into());
    let e = err_of(Dataset::open(&seq));
    assert!(e.contains("times.txt:3: time 'nan' is not"), "{e}");
    edit(&times, |l| l[2] = "1e300".into());
    let e = err_of(Dataset::open(&seq));
    assert!(
        e.contains("times.txt:3: time '1e300' is not a time in seconds"),
        "{e}"
    );
    let Some((d, seq)) = kitti_copy(4) else {
        return;
    };
    // calibration rows
    let calib = seq.join("calib.txt");
    edit(&calib, |l| l[1] = l[1][..40].to_string());
    let e = err_of(Dataset::open(&seq));
    assert!(
        e.contains("calib.txt:2: P1: expected 12 numbers, found"),
        "{e}"
    );
    edit(&calib, |l| l.truncate(1));
    let e = err_of(Dataset::open(&seq));
    assert!(
        e.contains("calib.txt: image_1/ exists but there is no P1 row"),
        "{e}"
    );
    edit(&calib, |l| l[0] = l[0].replace("P0:", "P9:"));
    let e = err_of(Dataset::open(&seq));
    assert!(e.contains("calib.txt: no P0 row"), "{e}");
    let Some((d2, seq)) = kitti_copy(4) else {
        return;
    };
    // ground truth with a missing pose, found by the linter
    edit(&d2.path().join("poses/01.txt"), |l| {
        l.pop();
        l[1] = "1 0 0".into();
    });
    let r = validate(&seq, &OpenOptions::default());
    let msgs: Vec<String> = r.errors.iter().map(|e| e.to_string()).collect();
    assert!(
        msgs[0].contains("poses/01.txt:2: expected 12 numbers (3x4 [R | t]), found 3"),
        "{msgs:?}"
    );
    assert!(
        msgs[1].contains("poses/01.txt: 3 poses for 4 frames"),
        "{msgs:?}"
    );
    // a missing image and an image of the wrong size
    std::fs::remove_file(seq.join("image_1/000001.png")).unwrap();
    write_png(&seq.join("image_0/000002.png"), 100, 20);
    let ds = Dataset::open(&seq).unwrap();
    assert_eq!(ds.info().frames.count, 3);
    let w = ds.faults().first()[0].error.to_string();
    assert!(
        w.contains("times.txt:2: frame 1: image")
            && w.contains("image_1/000001.png does not exist"),
        "{w}"
    );
    let errs: Vec<String> = ds
        .measurements()
        .unwrap()
        .filter_map(|r| r.err())
        .map(|e| e.to_string())
        .collect();
    assert!(
        errs[0].contains("image_0/000002.png: image is 100x20, expected 1241x376"),
        "{errs:?}"
    );
    drop(d);
}

// ------------------------------------------------------------------ measurement streams

#[test]
fn shared_streams_load() {
    let Some(root) = shared("streams") else {
        return;
    };
    // (stream, cameras, IMU rows, frames, observations of cam0)
    for (name, ncam, n_imu, n_frames, obs0) in [
        ("udel_gore_mono", 1, 68140, 1702, 170187),
        ("udel_gore_stereo", 2, 68140, 1702, 170195),
        ("tumvi_room1_stereo", 2, 26649, 2663, 266278),
    ] {
        let p = root.join(name);
        assert_eq!(detect_format(&p).unwrap(), Format::Stream, "{name}");
        let ds = Dataset::open(&p).unwrap();
        let i = ds.info();
        assert_eq!(i.camera_count(), ncam, "{name}");
        assert_eq!(i.imu.as_ref().unwrap().samples.count, n_imu, "{name}");
        assert_eq!(i.frames.count, n_frames, "{name}");
        assert_eq!(i.cameras[0].observations, Some(obs0), "{name}");
        assert!(i.ground_truth.is_some());
        assert_eq!(i.rig.as_ref().unwrap().cameras.len(), ncam);
        assert!(ds.faults().is_empty(), "{name}");
    }
    // stream one fully: counts and time order
    let ds = Dataset::open(&root.join("udel_gore_stereo")).unwrap();
    let (mut n_imu, mut n_frames, mut n_obs1, mut last) = (0, 0, 0, i64::MIN);
    let mut first_frame = None;
    for m in ds.measurements().unwrap() {
        let m = m.unwrap();
        assert!(m.t_ns() >= last);
        last = m.t_ns();
        match m {
            Measurement::Imu(_) => n_imu += 1,
            Measurement::Features(f) => {
                assert_eq!(f.cams.len(), 2);
                n_obs1 += f.cams[1].len();
                n_frames += 1;
                first_frame.get_or_insert(f);
            }
            Measurement::Images(_) => panic!("a stream has no images"),
        }
    }
    assert_eq!((n_imu, n_frames, n_obs1), (68140, 1702, 170191));
    let f = first_frame.unwrap();
    assert_eq!(f.t_ns, 1001831429052);
    assert_eq!(
        f.cams[0][0],
        measurement::FeatureObs {
            id: 3216,
            uv: [482.127, 191.741]
        }
    );
}

// ------------------------------------------------------------------ MCAP

fn test_image(w: u32, h: u32, k: u32) -> GrayImage {
    GrayImage::from_u8(
        w,
        h,
        (0..w * h).map(|i| ((i * 7 + k * 13) % 251) as u8).collect(),
    )
}

fn imu_at(t: i64) -> ImuSample {
    let x = t as f64 * 1e-9;
    ImuSample {
        t_ns: t,
        gyro: Vector3::new(0.1, x, -0.3),
        accel: Vector3::new(x, 0.2, 9.81),
    }
}

/// Stereo camera (20 Hz) + IMU (200 Hz) for 0.5 s; images are logged 30 ms after their stamp,
/// cam1 before cam0, as recorders do.
/// Byte offset and compression of the first chunk record of an MCAP file.
fn first_chunk(bytes: &[u8]) -> (usize, String) {
    let mut pos = 8;
    while bytes[pos] != 0x06 {
        pos += 9 + u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
    }
    let c = pos + 9 + 28;
    let n = u32::from_le_bytes(bytes[c..c + 4].try_into().unwrap()) as usize;
    let name = String::from_utf8(bytes[c + 4..c + 4 + n].to_vec()).unwrap();
    (pos, name)
}

fn write_mcap(path: &Path) {
    let mut w = Ros2McapWriter::create(path).unwrap();
    let c0 = w.add_image_topic("/cam0/image_raw").unwrap();
    let c1 = w.add_image_topic("/cam1/image_raw").unwrap();
    let imu = w.add_imu_topic("/imu0").unwrap();
    let t0 = 1_700_000_000_000_000_000i64;
    let mut log: Vec<(u64, u8, i64)> = Vec::new();
    for k in 0..100 {
        let t = t0 + k * 5_000_000;
        log.push(((t + 1_000_000) as u64, 2, t));
        if k % 10 == 0 {
            log.push(((t + 30_000_000) as u64, 1, t));
            log.push(((t + 31_000_000) as u64, 0, t));
        }
    }
    log.sort();
    for (lt, what, t) in log {
        let k = ((t - t0) / 50_000_000) as u32;
        match what {
            2 => w.write_imu(imu, lt, &imu_at(t)).unwrap(),
            0 => w.write_image(c0, lt, t, &test_image(16, 8, k)).unwrap(),
            _ => {
                let img = test_image(16, 8, k + 100);
                let Pixels::U8(d) = &img.pixels else {
                    unreachable!()
                };
                let rgb: Vec<u8> = d.iter().flat_map(|&g| [g, g, g]).collect();
                w.write_image_raw(c1, lt, t, 16, 8, "rgb8", 48, rgb)
                    .unwrap()
            }
        }
    }
    w.finish().unwrap();
}

#[test]
fn mcap_write_read_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("rec.mcap");
    write_mcap(&p);
    assert_eq!(detect_format(&p).unwrap(), Format::Mcap);
    let ds = Dataset::open(&p).unwrap();
    let i = ds.info();
    assert_eq!(i.topics.len(), 3);
    assert_eq!(
        i.cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>(),
        ["/cam0/image_raw", "/cam1/image_raw"]
    );
    assert_eq!(i.frames.count, 10);
    assert_eq!(i.imu.as_ref().unwrap().samples.count, 100);
    assert_eq!(i.image_size(), Some((16, 8)));
    assert!((i.imu_rate_hz().unwrap() - 200.0).abs() < 1e-9);
    let (v, it) = collect(&ds);
    assert_sorted(&v);
    assert!(it.fault_counts().is_empty(), "{:?}", it.warnings());
    let (imus, frames) = imus_and_frames(&v);
    assert_eq!((imus.len(), frames.len()), (100, 10));
    for s in &imus {
        assert_eq!(**s, imu_at(s.t_ns));
    }
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.t_ns, 1_700_000_000_000_000_000 + k as i64 * 50_000_000);
        assert_eq!(f.images[0], test_image(16, 8, k as u32));
        // rgb8 gray → the same gray
        assert_eq!(f.images[1], test_image(16, 8, k as u32 + 100));
    }
    // a folder with one .mcap in it (rosbag2 layout) is found too
    assert_eq!(detect_format(d.path()).unwrap(), Format::Mcap);
    // explicit topics; a wrong one is named
    let o = OpenOptions {
        image_topics: vec!["/cam1/image_raw".into()],
        imu_topic: Some("/imu0".into()),
        ..Default::default()
    };
    assert_eq!(Dataset::open_with(&p, &o).unwrap().info().camera_count(), 1);
    let o = OpenOptions {
        image_topics: vec!["/imu0".into()],
        ..Default::default()
    };
    let e = err_of(Dataset::open_with(&p, &o));
    assert!(
        e.contains(
            "topic /imu0, message index 0: not a usable image topic: schema 'sensor_msgs/msg/Imu'"
        ),
        "{e}"
    );
    let o = OpenOptions {
        image_topics: vec!["/cam9".into()],
        ..Default::default()
    };
    let e = err_of(Dataset::open_with(&p, &o));
    assert!(
        e.contains("no topic '/cam9'; the topics are: /cam0/image_raw"),
        "{e}"
    );
}

#[test]
fn mcap_calibration_and_ground_truth_beside_the_file() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("rec_0.mcap");
    write_mcap(&p);
    // nothing beside it: no calibration (the run asks for --calib), no ground truth
    let ds = Dataset::open(&p).unwrap();
    assert!(ds.info().rig.is_none() && ds.info().calib_files.is_empty());
    assert!(ds.info().ground_truth.is_none());
    let kalibr = concat!(env!("CARGO_MANIFEST_DIR"), "/../../datasets/euroc/");
    let camchain = std::fs::read_to_string(format!("{kalibr}kalibr_imucam_chain.yaml")).unwrap();
    let cal = d.path().join(datasets::MCAP_CALIB_FILE);
    // a calibration of other image sizes is an error
    std::fs::write(&cal, &camchain).unwrap();
    let e = err_of(Dataset::open(&p));
    assert!(
        e.contains("image is 16x8, the calibration of cam0 says 752x480"),
        "{e}"
    );
    // a broken one names its file
    std::fs::write(&cal, "cam0: [").unwrap();
    let e = err_of(Dataset::open(d.path()));
    assert!(e.contains("kalibr_imucam_chain.yaml"), "{e}");
    // the right one is found, with the IMU file and the ground truth, from the file or the folder
    std::fs::write(&cal, camchain.replace("[752, 480]", "[16, 8]")).unwrap();
    let imu = d.path().join(datasets::MCAP_IMU_CALIB_FILE);
    std::fs::copy(format!("{kalibr}kalibr_imu_chain.yaml"), &imu).unwrap();
    let gt = d.path().join(datasets::MCAP_GROUND_TRUTH_FILE);
    std::fs::create_dir_all(gt.parent().unwrap()).unwrap();
    let row = |t: i64| format!("{t},0,0,0,1,0,0,0,0,0,0,0,0,0,0,0,0\n");
    let t0 = 1_700_000_000_000_000_000i64;
    std::fs::write(&gt, format!("#t\n{}{}", row(t0), row(t0 + 5_000_000))).unwrap();
    for path in [p.as_path(), d.path()] {
        let ds = Dataset::open(path).unwrap();
        let i = ds.info();
        let rig = i.rig.as_ref().unwrap();
        assert_eq!(rig.cameras.len(), 2);
        assert_eq!((rig.cameras[1].width, rig.cameras[1].height), (16, 8));
        assert!(rig.imu.is_some());
        assert_eq!(i.calib_files, [cal.clone(), imu.clone()]);
        assert_eq!(i.ground_truth.as_ref(), Some(&gt));
    }
    assert!(validate(&p, &OpenOptions::default()).usable());
    // a given calibration wins
    std::fs::write(&cal, "cam0: [").unwrap();
    let mut given =
        calib::load_kalibr(&Path::new(kalibr).join("kalibr_imucam_chain.yaml"), None).unwrap();
    for c in &mut given.cameras {
        (c.width, c.height) = (16, 8);
    }
    let o = OpenOptions {
        rig: Some(given),
        ..Default::default()
    };
    let ds = Dataset::open_with(&p, &o).unwrap();
    assert!(ds.info().rig.is_some() && ds.info().calib_files.is_empty());
}

#[test]
fn mcap_bad_input() {
    let d = tempfile::tempdir().unwrap();
    // truncated file
    let p = d.path().join("rec.mcap");
    write_mcap(&p);
    let bytes = std::fs::read(&p).unwrap();
    let cut = d.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = err_of(Dataset::open(&cut));
    assert!(e.contains("cut.mcap: corrupt MCAP"), "{e}");
    // the magic followed by garbage: a record length of ~2^64 must not be allocated
    let junk = d.path().join("junk.mcap");
    let mut j = bytes[..8].to_vec();
    j.extend_from_slice(&[0x01, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff]);
    j.extend_from_slice(&[0xa5; 4096]);
    std::fs::write(&junk, &j).unwrap();
    let e = err_of(Dataset::open(&junk));
    assert!(e.contains("junk.mcap: corrupt MCAP"), "{e}");
    // a small file whose second record claims 1 GiB: refused before anything is allocated
    let big = d.path().join("big.mcap");
    let mut j = bytes[..8].to_vec();
    j.push(0x01); // header record: profile "", library "x"
    j.extend_from_slice(&9u64.to_le_bytes());
    j.extend_from_slice(&[0, 0, 0, 0, 1, 0, 0, 0, b'x']);
    let at = j.len();
    j.push(0x03); // a schema record of 1 GiB
    j.extend_from_slice(&(1u64 << 30).to_le_bytes());
    j.resize(139, 0x5a);
    std::fs::write(&big, &j).unwrap();
    for e in [
        err_of(Dataset::open(&big)),
        validate(&big, &OpenOptions::default()).errors[0].to_string(),
    ] {
        assert!(
            e.contains(&format!(
                "big.mcap: corrupt MCAP: record at byte {at} (opcode 0x03) claims 1073741824 bytes, the file has 139 bytes"
            )),
            "{e}"
        );
    }
    // a chunk declaring 500 MB more (or 1 byte less) than it decompresses to: refused before
    // the mcap reader allocates the declared size
    let (at, compression) = first_chunk(&bytes);
    assert!(
        compression == "zstd" || compression == "lz4",
        "{compression}"
    );
    let size_at = at + 9 + 16;
    let declared = u64::from_le_bytes(bytes[size_at..size_at + 8].try_into().unwrap());
    for (claim, holds) in [
        (declared + 500_000_000, format!("holds {declared}")),
        (declared - 1, "holds more".to_string()),
    ] {
        let mut b = bytes.clone();
        b[size_at..size_at + 8].copy_from_slice(&claim.to_le_bytes());
        let bad = d.path().join("chunk.mcap");
        std::fs::write(&bad, &b).unwrap();
        let e = err_of(Dataset::open(&bad));
        assert!(
            e.contains(&format!(
                "chunk.mcap: corrupt MCAP: chunk at byte {at}: declares {claim} uncompressed bytes and {holds}"
            )),
            "{e}"
        );
    }
    // IMU only: no image topic
    let p = d.path().join("imu.mcap");
    let mut w = Ros2McapWriter::create(&p).unwrap();
    let imu = w.add_imu_topic("/imu").unwrap();
    w.write_imu(imu, 1, &imu_at(1)).unwrap();
    w.finish().unwrap();
    let e = err_of(Dataset::open(&p));
    assert!(
        e.contains("no usable image topic") && e.contains("/imu [sensor_msgs/msg/Imu / cdr]"),
        "{e}"
    );
    // images whose size changes, undecodable and unsupported encodings
    let p = d.path().join("odd.mcap");
    let mut w = Ros2McapWriter::create(&p).unwrap();
    let cam = w.add_image_topic("/cam").unwrap();
    w.write_image(cam, 1, 10, &test_image(8, 4, 0)).unwrap();
    w.write_image_raw(cam, 2, 20, 8, 4, "yuv422", 16, vec![0; 64])
        .unwrap();
    w.write_raw(cam, 3, &[0, 1, 0, 0, 9]).unwrap();
    w.write_image(cam, 4, 40, &test_image(8, 4, 1)).unwrap();
    w.write_image(cam, 5, 50, &test_image(4, 4, 1)).unwrap();
    w.finish().unwrap();
    let ds = Dataset::open(&p).unwrap();
    let mut it = ds.measurements().unwrap();
    assert_eq!(it.next().unwrap().unwrap().t_ns(), 10);
    assert_eq!(it.next().unwrap().unwrap().t_ns(), 40);
    let e = it.next().unwrap().unwrap_err().to_string();
    assert!(
        e.contains("topic /cam, message index 4: image is 4x4, expected 8x4"),
        "{e}"
    );
    assert!(it.next().is_none());
    let w = it.warnings();
    assert_eq!(it.fault_counts()[&FaultKind::UndecodableMessage], 2);
    assert!(
        w[0].contains("topic /cam, message index 1: image encoding 'yuv422' is not supported"),
        "{w:?}"
    );
    assert!(
        w[1].contains("topic /cam, message index 2: CDR decoding failed"),
        "{w:?}"
    );
}

#[test]
fn mcap_shared_files() {
    let Some(root) = shared("mcap") else { return };
    // 1. synthetic rosbags file: 94 channels, one Imu and one raw Image topic; its images
    //    have 30 bytes of data for 640x480 rgb8 and must be rejected cleanly
    let p = root.join("rosbags-rs_test_bag_mcap/test_bag_mcap.mcap");
    let ds = Dataset::open(&p).unwrap();
    let i = ds.info();
    assert_eq!(i.topics.len(), 94);
    assert_eq!(i.topics.iter().map(|t| t.messages).sum::<u64>(), 188);
    assert!(
        i.topics
            .iter()
            .all(|t| t.schema_encoding == "ros2msg" && t.message_encoding == "cdr")
    );
    let kinds = |k| {
        i.topics
            .iter()
            .filter(|t| t.kind == k)
            .map(|t| t.topic.as_str())
            .collect::<Vec<_>>()
    };
    assert_eq!(kinds(TopicKind::Image), ["/test/sensor_msgs/image"]);
    assert_eq!(kinds(TopicKind::Imu), ["/test/sensor_msgs/imu"]);
    assert_eq!(i.image_size(), Some((640, 480)));
    let (v, it) = collect(&ds);
    assert_eq!(v.len(), 2);
    let Measurement::Imu(s) = &v[0] else { panic!() };
    // header.stamp, not the log time
    assert_eq!(s.t_ns, 1_749_315_324_953_324_032);
    assert_eq!(s.gyro, Vector3::new(0.01, 0.02, 0.03));
    assert_eq!(s.accel, Vector3::new(0.1, 0.2, 9.8));
    assert_eq!(
        v[1].t_ns() - v[0].t_ns(),
        1_749_315_325_013_542_912 - 1_749_315_324_953_324_032
    );
    assert_eq!(it.fault_counts()[&FaultKind::UndecodableMessage], 2);
    let w = it.warnings();
    assert!(w[0].contains("topic /test/sensor_msgs/image, message index 0: image data has 30 bytes, but step x height = 1920 x 480 = 921600 bytes"), "{w:?}");
    // 2. a real ROS 2 bag without camera or IMU
    let e = err_of(Dataset::open(
        &root.join("evo_nav2_turtlebot/nav2_turtlebot.mcap"),
    ));
    assert!(
        e.contains("no usable image topic") && e.contains("/odom [nav_msgs/msg/Odometry / cdr]"),
        "{e}"
    );
    // 3. ros2msg schemas, message encoding wrong_format
    let e = err_of(Dataset::open(&root.join("rosbag2_wrong_rmw_test")));
    assert!(
        e.contains("no usable image topic")
            && e.contains("/test_topic [test_msgs/msg/BasicTypes / wrong_format]"),
        "{e}"
    );
    // 4. ROS 1 images and IMU are listed but not usable
    let p = root.join("pointcloudset_ouster_ros1/test.mcap");
    let e = err_of(Dataset::open(&p));
    assert!(
        e.contains("/os1_cloud_node/imu [sensor_msgs/Imu / ros1]"),
        "{e}"
    );
    let o = OpenOptions {
        image_topics: vec!["/img_node/range_image".into()],
        ..Default::default()
    };
    let e = err_of(Dataset::open_with(&p, &o));
    assert!(e.contains("topic /img_node/range_image, message index 0: not a usable image topic: schema 'sensor_msgs/Image' (ros1msg), message encoding 'ros1'"), "{e}");
}

// ------------------------------------------------------------------ detection

#[test]
fn detection_errors_name_the_path() {
    let d = tempfile::tempdir().unwrap();
    let e = detect_format(&d.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope") && e.contains("No such file"), "{e}");
    let e = detect_format(d.path()).unwrap_err().to_string();
    assert!(e.contains("cannot tell the dataset format"), "{e}");
    let f = d.path().join("x.txt");
    std::fs::write(&f, "hello").unwrap();
    let e = detect_format(&f).unwrap_err().to_string();
    assert!(
        e.contains("x.txt: a file that is not an MCAP recording"),
        "{e}"
    );
    std::fs::create_dir_all(d.path().join("sequences/00/image_0")).unwrap();
    std::fs::create_dir_all(d.path().join("sequences/01/image_0")).unwrap();
    std::fs::write(d.path().join("sequences/00/times.txt"), "0\n").unwrap();
    std::fs::write(d.path().join("sequences/01/times.txt"), "0\n").unwrap();
    assert_eq!(detect_format(d.path()).unwrap(), Format::Kitti);
    let e = err_of(Dataset::open(d.path()));
    assert!(e.contains("holds 2 sequences; pass one of them"), "{e}");
}

#[test]
fn kitti_camera_error_names_the_calibration_line() {
    // found by the mutation tests: a non-positive focal length named calib.txt but no line
    let Some((_d, seq)) = kitti_copy(4) else {
        return;
    };
    edit(&seq.join("calib.txt"), |l| {
        let mut f: Vec<String> = l[1].split_whitespace().map(String::from).collect();
        f[1] = "-1".into();
        l[1] = f.join(" ");
    });
    let e = err_of(Dataset::open(&seq));
    assert!(
        e.contains("calib.txt:2: P1: focal lengths must be positive (fx -1,"),
        "{e}"
    );
}
