//! `rootvio run` on damaged image datasets (issue 14 item 6): every case either stops with one
//! line `rootvio: error: …` naming the file (and line or message) and exit code 2, or goes on,
//! counts the fault in the report's `faults` and writes a trajectory without NaN.
//!
//! One simulated EuRoC folder (3 s, rendered stereo + IMU) and one MCAP recording (1 s) are
//! made once per test and copied and damaged per case.

use std::path::{Path, PathBuf};
use std::process::Output;

mod common;
use common::{copy_dir, rootvio, simulate, stderr};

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

/// A fresh copy of `base` named `name` under `root`.
fn copy(base: &Path, root: &Path, name: &str) -> PathBuf {
    let d = root.join(name);
    copy_dir(base, &d);
    d
}

/// A run that goes on: exit 0, no panic, the report's faults as expected, the trajectory
/// finite and not empty. Returns the report.
fn run_ok(dataset: &Path, extra: &[&str], faults: &[(&str, u64)]) -> serde_json::Value {
    let report = dataset.with_extension("report.json");
    let traj = dataset.with_extension("tum");
    let mut args = vec![
        "run",
        "--dataset",
        s(dataset),
        "--quiet",
        "--report",
        s(&report),
        "--out-traj",
        s(&traj),
    ];
    args.extend_from_slice(extra);
    let o = rootvio(&args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{}: {err}", dataset.display());
    assert!(!err.contains("panicked"), "{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    // the input's faults: the back end's outlier rejections (also in `faults`) vary with it
    let mut got = r["faults"].as_object().unwrap().clone();
    got.retain(|k, _| !k.starts_with("outlier_"));
    assert_eq!(
        got.len(),
        faults.len(),
        "{}: faults {got:?}",
        dataset.display()
    );
    for (k, n) in faults {
        assert_eq!(
            got.get(*k).and_then(|v| v.as_u64()),
            Some(*n),
            "{k}: {got:?}"
        );
    }
    let text = std::fs::read_to_string(&traj).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert!(
        rows.len() > 5,
        "{}: {} poses",
        dataset.display(),
        rows.len()
    );
    for l in &rows {
        for v in l.split_whitespace() {
            let v: f64 = v.parse().unwrap();
            assert!(v.is_finite(), "{}: {l}", dataset.display());
        }
    }
    r
}

/// The error of a run that cannot go on.
fn run_err(dataset: &Path, extra: &[&str], needles: &[&str]) {
    let mut args = vec!["run", "--dataset", s(dataset)];
    args.extend_from_slice(extra);
    assert_one_line_error(&rootvio(&args), needles);
}

/// The (sorted) image files of `cam` in an EuRoC folder.
fn images(ds: &Path, cam: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(ds.join("mav0").join(cam).join("data"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

#[test]
fn euroc_faults_stop_with_one_line_or_are_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let base = root.join("base");
    simulate(&base, "euroc", "3");

    // wrong path; a folder or file of no known format
    run_err(&root.join("nope"), &[], &["nope"]);
    let unknown = root.join("unknown");
    std::fs::create_dir_all(&unknown).unwrap();
    std::fs::write(unknown.join("notes.txt"), "hello\n").unwrap();
    run_err(
        &unknown,
        &[],
        &["unknown", "cannot tell the dataset format"],
    );
    run_err(
        &unknown.join("notes.txt"),
        &[],
        &["notes.txt", "not an MCAP"],
    );

    // images of another size than the calibration says
    let d = copy(&base, root, "size");
    let yaml = d.join("mav0/cam0/sensor.yaml");
    let t = std::fs::read_to_string(&yaml).unwrap();
    assert!(t.contains("resolution: [752, 480]"), "{t}");
    std::fs::write(&yaml, t.replace("[752, 480]", "[640, 480]")).unwrap();
    run_err(
        &d,
        &[],
        &["cam0/data/", ".png", "752x480", "640x480", "data.csv:2"],
    );
    // one image in the middle of another size (found while decoding)
    let d = copy(&base, root, "midsize");
    let mid = images(&d, "cam1")[20].clone();
    let mut png = Vec::new();
    write_gray_png(&mut png, 16, 8); // a valid 8-bit gray PNG of 16x8 pixels
    std::fs::write(&mid, png).unwrap();
    run_err(&d, &[], &[s(&mid), "16x8", "752x480"]);

    // images missing, truncated, corrupt, not a PNG: the frame is dropped and counted once
    let d = copy(&base, root, "missing");
    std::fs::remove_file(&images(&d, "cam0")[20]).unwrap();
    run_ok(&d, &[], &[("unreadable_image", 1)]);
    let d = copy(&base, root, "broken");
    let cam0 = images(&d, "cam0");
    let f = std::fs::File::options()
        .write(true)
        .open(&cam0[15])
        .unwrap();
    f.set_len(2000).unwrap(); // truncated
    let mut bytes = std::fs::read(&cam0[25]).unwrap();
    for b in &mut bytes[300..3300] {
        *b ^= 0x5a; // corrupt deflate stream
    }
    std::fs::write(&cam0[25], bytes).unwrap();
    std::fs::write(&images(&d, "cam1")[35], b"XXXXXXXX not a png").unwrap();
    run_ok(&d, &[], &[("unreadable_image", 3)]);
    run_ok(&d, &["--backend", "filter"], &[("unreadable_image", 3)]);
    // `info` decodes every image: the three fail it with one line naming the first ones
    let o = rootvio(&["info", s(&d)]);
    assert_one_line_error(
        &o,
        &[
            "3 of ",
            " images unreadable: ",
            s(&cam0[15]),
            s(&cam0[25]),
            "corrupt PNG",
        ],
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("images:       ") && out.contains(", 3 unreadable"),
        "{out}"
    );
    let o = rootvio(&["info", s(&base)]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && out.contains(", 0 unreadable"),
        "{out}{}",
        stderr(&o)
    );

    // no IMU where VIO is asked (VO still runs)
    let d = copy(&base, root, "noimu");
    std::fs::remove_dir_all(d.join("mav0/imu0")).unwrap();
    run_err(&d, &[], &["noimu", "no IMU", "--vo"]);
    run_err(&d, &["--backend", "filter"], &["noimu", "no IMU"]);
    run_ok(&d, &["--vo"], &[]);

    // one image stamped out of order (a clock step back): its row dropped and counted, with
    // what follows from it (a gap in cam0's stamps, the cam1 frame without partner); the run
    // goes on (issue 16: an isolated backward jump is recoverable)
    let d = copy(&base, root, "order");
    let csv = d.join("mav0/cam0/data.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.swap(10, 11);
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    run_ok(
        &d,
        &[],
        &[
            ("time_backwards", 1),
            ("frame_gap", 1),
            ("unpaired_frame", 1),
        ],
    );
    // out of order in many places (more than a few clock jumps): still a clear error naming
    // the csv and line
    for k in [20, 30, 40] {
        lines.swap(k, k + 1);
    }
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    run_err(
        &d,
        &[],
        &["cam0/data.csv:12", "not sorted", "4 backward jumps"],
    );

    // an IMU gap of 1.2 s: counted, the frames inside it dropped, the back end starts over
    let d = copy(&base, root, "gap");
    let csv = d.join("mav0/imu0/data.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            let t: i64 = match l.split(',').next().unwrap().parse() {
                Ok(t) => t,
                Err(_) => return true, // header
            };
            !(1_001_200_000_001..1_002_400_000_000).contains(&t)
        })
        .collect();
    std::fs::write(&csv, kept.join("\n") + "\n").unwrap();
    for backend in ["smoother", "filter"] {
        let r = run_ok(&d, &["--backend", backend], &[("imu_gap", 1)]);
        let events = r.to_string();
        assert!(events.contains("reset: IMU gap of 1.200 s"), "{events}");
        // started from the ground truth: both sides of the gap in its frame, a small ATE
        let r = run_ok(
            &d,
            &["--backend", backend, "--init", "gt"],
            &[("imu_gap", 1)],
        );
        let ate = r["ate"]["rmse_m"].as_f64().unwrap();
        assert!(ate < 0.05, "{backend}: ATE {ate} m");
    }
}

/// A valid 8-bit gray PNG of `w`x`h` pixels (stored deflate blocks, no compression library).
fn write_gray_png(out: &mut Vec<u8>, w: u32, h: u32) {
    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend(&body);
        out.extend(crc32(&body).to_be_bytes());
    }
    out.extend(b"\x89PNG\r\n\x1a\n");
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(out, b"IHDR", &ihdr);
    let raw: Vec<u8> = (0..h)
        .flat_map(|_| std::iter::once(0u8).chain(std::iter::repeat_n(128u8, w as usize)))
        .collect();
    // zlib: header, one stored block, adler32
    let mut z = vec![0x78, 0x01, 0x01];
    z.extend((raw.len() as u16).to_le_bytes());
    z.extend((!(raw.len() as u16)).to_le_bytes());
    z.extend(&raw);
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        b = (b + a) % 65521;
    }
    z.extend(((b << 16) | a).to_be_bytes());
    chunk(out, b"IDAT", &z);
    chunk(out, b"IEND", &[]);
}

#[test]
fn mcap_faults_stop_with_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let base = root.join("bag");
    simulate(&base, "mcap", "1");
    let mcap = |d: &Path| {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|e| e == "mcap"))
            .unwrap()
    };

    // a damaged chunk: its CRC fails before any of its messages is used
    let d = copy(&base, root, "chunk");
    let f = mcap(&d);
    let mut bytes = std::fs::read(&f).unwrap();
    let n = bytes.len();
    for b in &mut bytes[n / 3..n / 3 + 4000] {
        *b ^= 0xa5;
    }
    std::fs::write(&f, bytes).unwrap();
    run_err(&d, &[], &[s(&f), "corrupt MCAP"]);

    // the image topic in another message encoding than CDR: named with its encoding
    let d = root.join("encoding");
    std::fs::create_dir_all(&d).unwrap();
    for e in std::fs::read_dir(&base).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|e| e == "yaml") && !p.ends_with("metadata.yaml") {
            std::fs::copy(&p, d.join(p.file_name().unwrap())).unwrap();
        }
    }
    let f = d.join("encoding_0.mcap");
    let mut w = datasets::Ros2McapWriter::create(&f).unwrap();
    let cam = w
        .add_channel(
            "/cam0/image_raw",
            "sensor_msgs/msg/Image",
            "ros2msg",
            "ros1",
            "uint32 height\n",
        )
        .unwrap();
    let imu = w.add_imu_topic("/imu0").unwrap();
    for k in 0..20i64 {
        let t = 1_000_000_000_000 + k * 5_000_000;
        let s = measurement::ImuSample {
            t_ns: t,
            gyro: nalgebra::Vector3::zeros(),
            accel: nalgebra::Vector3::new(0.0, 0.0, 9.81),
        };
        w.write_imu(imu, t as u64, &s).unwrap();
        if k % 4 == 0 {
            w.write_raw(cam, t as u64, &[0u8; 64]).unwrap();
        }
    }
    w.finish().unwrap();
    run_err(
        &d,
        &[],
        &[s(&f), "no usable image topic", "/cam0/image_raw", "ros1"],
    );
}
