//! Round trips, shared-data reads and bad-input errors.

use super::*;
use geometry::SO3;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn random_traj(n: usize, seed: u64, with_cov: bool) -> Trajectory {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = 1_403_636_579_763_555_584i64;
    let mut poses = Vec::new();
    let mut covs = Vec::new();
    for _ in 0..n {
        t += rng.random_range(1..50_000_000);
        let w = Vector3::new(
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
        );
        let p = Vector3::new(
            rng.random_range(-100.0..100.0),
            rng.random_range(-1e-3..1e-3),
            rng.random_range(-5.0..5.0),
        );
        poses.push(StampedPose {
            t_ns: t,
            pose: SE3::new(SO3::exp(&w), p),
        });
        let mut m = [[0.0; 3]; 3];
        let mut q = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in r..3 {
                m[r][c] = rng.random_range(-1e-4..1e-4);
                m[c][r] = m[r][c];
                q[r][c] = rng.random_range(-1e-2..1e-2);
                q[c][r] = q[r][c];
            }
        }
        covs.push((m, q));
    }
    Trajectory {
        poses,
        cov: with_cov.then_some(covs),
    }
}

fn write_file(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn tum_euroc_openvins_round_trip_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let tr = random_traj(200, 1, false);
    let p = dir.path().join("a.tum");
    write_tum(&p, &tr).unwrap();
    assert_eq!(read_tum(&p).unwrap(), tr);
    assert_eq!(read_auto(&p).unwrap(), tr);
    assert_eq!(sniff_format(&p).unwrap(), Format::Tum);

    let p = dir.path().join("a.csv");
    write_euroc(&p, &tr).unwrap();
    assert_eq!(read_euroc(&p).unwrap(), tr);
    assert_eq!(sniff_format(&p).unwrap(), Format::Euroc);

    let trc = random_traj(50, 2, true);
    let p = dir.path().join("a.ov");
    write_openvins(&p, &trc).unwrap();
    assert_eq!(read_openvins(&p).unwrap(), trc);
    assert_eq!(read_auto(&p).unwrap(), trc);
    // Without covariance the OpenVINS writer falls back to 8 columns (= TUM).
    write_openvins(&p, &tr).unwrap();
    assert_eq!(read_tum(&p).unwrap(), tr);

    // A second write of what was read is byte-identical.
    let p2 = dir.path().join("b.tum");
    write_tum(&p2, &read_tum(&dir.path().join("a.tum")).unwrap()).unwrap();
    assert_eq!(
        std::fs::read(&p2).unwrap(),
        std::fs::read(dir.path().join("a.tum")).unwrap()
    );
}

#[test]
fn euroc_states_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let tr = random_traj(30, 3, false);
    let states: Vec<NavStateRecord> = tr
        .poses
        .iter()
        .enumerate()
        .map(|(k, p)| NavStateRecord {
            t_ns: p.t_ns,
            pose: p.pose,
            vel: Vector3::new(k as f64 * 0.1, -1.5, 2e-7),
            bias_gyro: Vector3::new(1e-5, -2e-5, 3e-5),
            bias_accel: Vector3::new(-0.01, 0.02, k as f64 * 1e-3),
        })
        .collect();
    let p = dir.path().join("gt.csv");
    write_euroc_states(&p, &states).unwrap();
    assert_eq!(read_euroc_states(&p).unwrap(), states);
    assert_eq!(read_euroc(&p).unwrap(), tr);
}

#[test]
fn kitti_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let tr = random_traj(100, 4, false);
    let p = dir.path().join("poses.txt");
    let tp = dir.path().join("times.txt");
    write_kitti(&p, &tr, Some(&tp)).unwrap();
    let back = read_kitti(&p, Some(&tp)).unwrap();
    assert_eq!(back.len(), tr.len());
    for (a, b) in back.poses.iter().zip(&tr.poses) {
        assert_eq!(a.t_ns, b.t_ns);
        assert_eq!(a.pose.t, b.pose.t);
        let d = (a.pose.r.inverse() * b.pose.r).log().norm();
        assert!(d < 1e-15, "{d}");
    }
    // `times.txt` beside the poses is found without being named
    assert_eq!(read_kitti(&p, None).unwrap(), back);
    assert_eq!(read_auto(&p).unwrap(), back);
    assert_eq!(sniff_format(&p).unwrap(), Format::Kitti);
}

#[test]
fn kitti_without_times_file_is_refused_unless_a_rate_is_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let tr = random_traj(10, 7, false);
    // odometry layout: poses/05.txt and sequences/05/times.txt
    std::fs::create_dir_all(dir.path().join("poses")).unwrap();
    std::fs::create_dir_all(dir.path().join("sequences/05")).unwrap();
    let p = dir.path().join("poses/05.txt");
    let tp = dir.path().join("sequences/05/times.txt");
    write_kitti(&p, &tr, Some(&tp)).unwrap();
    let found = read_kitti(&p, None).unwrap();
    assert_eq!(found, read_kitti(&p, Some(&tp)).unwrap());
    assert_eq!(found.poses[4].t_ns, tr.poses[4].t_ns);
    assert_ne!(found.poses[4].t_ns, 4_000_000_000);

    std::fs::remove_file(&tp).unwrap();
    for e in [
        read_kitti(&p, None).unwrap_err().to_string(),
        read_auto(&p).unwrap_err().to_string(),
    ] {
        assert!(
            e.contains("05.txt: KITTI poses carry no time stamps"),
            "{e}"
        );
        assert!(e.contains("poses/times.txt"), "{e}");
        assert!(e.contains("sequences/05/times.txt"), "{e}");
        assert!(e.contains("pass the times file"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    let r = read_kitti_at_rate(&p, 10.0).unwrap();
    assert_eq!(r.len(), 10);
    assert_eq!(r.poses[3].t_ns, 300_000_000);
    assert_eq!(r.poses[3].pose.t, found.poses[3].pose.t);
    let e = read_kitti_at_rate(&p, 0.0).unwrap_err().to_string();
    assert!(e.contains("positive number of Hz"), "{e}");
}

#[test]
fn a_line_longer_than_64_kib_is_an_error_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let long = format!("1.0 0 0 0 0 0 0 1\n2.0 {}\n", "0".repeat(70_000));
    let p = write_file(&dir, "long.tum", &long);
    for e in [
        read_tum(&p).unwrap_err().to_string(),
        read_auto(&p).unwrap_err().to_string(),
    ] {
        assert!(
            e.ends_with("long.tum:2: line longer than 65536 bytes"),
            "{e}"
        );
    }
    // a line of exactly the cap is read (and then judged on its content)
    let edge = format!("1.0 0 0 0 0 0 0 1{}\n", " ".repeat(65536 - 17));
    let p = write_file(&dir, "edge.tum", &edge);
    assert_eq!(read_tum(&p).unwrap().len(), 1);
    if Path::new("/dev/zero").exists() {
        let t0 = std::time::Instant::now();
        let e = read_auto(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(
            e.contains("/dev/zero:1: line longer than 65536 bytes"),
            "{e}"
        );
        assert!(t0.elapsed().as_secs() < 5);
    }
}

/// `../shared/data/streams`; `None` (skip) or a failure as in [`shared_data::path`].
#[track_caller]
fn shared() -> Option<PathBuf> {
    shared_data::path("streams")
}

#[test]
fn reads_shared_openvins_stream_files() {
    let Some(s) = shared() else { return };
    let d = s.join("udel_gore_stereo");
    let gt = read_euroc_states(&d.join("state_groundtruth_estimate0/data.csv")).unwrap();
    assert_eq!(gt.len(), 1704);
    assert_eq!(gt[0].t_ns, 1_001_733_929_052);
    assert_eq!(gt[1].pose.t.x, 0.2619965219);
    assert_eq!(gt[1].bias_accel.z, -6.6237785412e-05);
    assert!((gt[1].pose.r.wxyz()[0] - 0.603583168870).abs() < 1e-11);
    let est = read_tum_with_cov6(
        &d.join("openvins/traj_estimate.txt"),
        &d.join("openvins/traj_estimate_cov.txt"),
    )
    .unwrap();
    assert_eq!(est.len(), 1702);
    assert_eq!(est.poses[0].t_ns, 1_001_831_429_052);
    let cov = est.cov.as_ref().unwrap();
    assert_eq!(cov[0].0[0][0], 2.92805799e-04);
    assert_eq!(cov[0].0[0][1], 3.03481778e-10);
    assert_eq!(cov[0].1[0][0], 2.50142581e-03);
    assert_eq!(cov[0].1[2][2], 2.50096011e-03);
    assert_eq!(cov[0].1[1][2], -1.20810276e-08);
    assert_eq!(
        read_auto(&d.join("basalt/traj_estimate_f64.txt"))
            .unwrap()
            .len(),
        1702
    );
    let e = sniff_format(&d.join("openvins/traj_estimate_cov.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("covariance file"), "{e}");
}

fn err_of(text: &str, name: &str, read: fn(&Path) -> Result<Trajectory>) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = write_file(&dir, name, text);
    read(&p).unwrap_err().to_string()
}

#[test]
fn bad_input_names_file_and_line() {
    let ok = "# header\n1.0 0 0 0 0 0 0 1\n";
    let cases: [(&str, &str); 7] = [
        ("2.0 0 0 0 0 0 1\n", ":2: expected 8 fields"),
        ("2.0 0 0 0 0 0 0 0\n", ":2: quaternion of zero norm"),
        ("2.0 0 nan 0 0 0 0 1\n", ":2: non-finite value 'nan'"),
        (
            "0.5 0 0 0 0 0 0 1\n",
            ":2: time stamp 500000000 ns is before the previous one",
        ),
        ("1.000000000 0 0 0 0 0 0 1\n", ":2: duplicate time stamp"),
        ("2.0 0 0 x 0 0 0 1\n", ":2: cannot parse 'x'"),
        ("2.0.0 0 0 0 0 0 0 1\n", ":2: cannot parse time '2.0.0'"),
    ];
    for (line, want) in cases {
        let text = format!("{ok}{line}").replacen("# header\n", "", 1);
        let e = err_of(&text, "bad.tum", read_tum);
        assert!(
            e.contains("bad.tum") && e.contains(want),
            "{e} (want {want})"
        );
    }
    let e = err_of("", "empty.tum", read_tum);
    assert!(e.ends_with("empty.tum: no poses in file"), "{e}");

    let e = err_of(
        "#t,x\n1,0,0,0,1,0,0,0\n2,0,0,0,1,0,0\n",
        "gt.csv",
        read_euroc,
    );
    assert!(e.contains("gt.csv:3: expected at least 8"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let p = write_file(&dir, "gt8.csv", "1,0,0,0,1,0,0,0\n");
    let e = read_euroc_states(&p).unwrap_err().to_string();
    assert!(e.contains("gt8.csv:1: expected at least 17"), "{e}");

    let e = err_of("1 0 0 0 0 1 0 0 0 0 2 0\n", "k.txt", |p| {
        read_kitti(p, None)
    });
    assert!(e.contains("k.txt:1: not a rotation matrix"), "{e}");
    let k = write_file(
        &dir,
        "k.txt",
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n",
    );
    let t = write_file(&dir, "t.txt", "0.0\n");
    let e = read_kitti(&k, Some(&t)).unwrap_err().to_string();
    assert!(e.contains("t.txt: 1 time stamps for 2 poses"), "{e}");

    let c = write_file(&dir, "c.txt", &format!("1.0{}\n", " 0".repeat(20)));
    let e = read_openvins_cov6(&c).unwrap_err().to_string();
    assert!(e.contains("c.txt:1: expected 22 fields"), "{e}");

    let w = dir.path().join("w.tum");
    let mut wr = PoseWriter::create(&w, Format::Tum).unwrap();
    let p = StampedPose {
        t_ns: 5,
        pose: SE3::identity(),
    };
    wr.write(&p).unwrap();
    let e = wr.write(&p).unwrap_err().to_string();
    assert!(e.contains("times must increase"), "{e}");

    let e = read_tum(&dir.path().join("missing.tum"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.tum"), "{e}");
}

#[test]
fn bom_crlf_and_unterminated_last_line_read_like_plain_text_and_binary_names_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let plain = write_file(&dir, "plain.tum", "1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n");
    let odd = write_file(
        &dir,
        "odd.tum",
        "\u{feff}1.0 0 0 0 0 0 0 1\r\n2.0 1 0 0 0 0 0 1",
    );
    let (a, b) = (read_tum(&plain).unwrap(), read_tum(&odd).unwrap());
    assert_eq!(a.len(), 2);
    assert_eq!(a.poses, b.poses);
    let bin = dir.path().join("bin.tum");
    std::fs::write(&bin, b"1.0 0 0 0 0 0 0 1\n\xff\xfe\x00garbage\n").unwrap();
    let e = read_auto(&bin).unwrap_err().to_string();
    assert!(e.contains("bin.tum:2: not valid UTF-8"), "{e}");
}

#[test]
fn quaternions_are_normalized_and_tum_order_is_xyzw() {
    let dir = tempfile::tempdir().unwrap();
    let p = write_file(&dir, "q.tum", "0 1 2 3 0 0 2 0\n1 1 2 3 0.5 0.5 0.5 0.5\n");
    let t = read_tum(&p).unwrap();
    assert_eq!(t.poses[0].pose.r.wxyz(), [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(t.poses[1].pose.r.wxyz(), [0.5, 0.5, 0.5, 0.5]);
    assert_eq!(t.poses[0].pose.t, Vector3::new(1.0, 2.0, 3.0));
    assert_eq!(t.poses[1].t_ns, 1_000_000_000);
}

#[test]
fn reads_shared_real_trajectories() {
    let Some(s) = shared() else { return };
    let data = s.parent().unwrap().to_path_buf();
    let mut n = 0;
    for e in std::fs::read_dir(data.join("trajectories")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "tum") {
            let t = read_auto(&p).unwrap();
            assert!(t.len() > 200, "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 10);
    let k = data.join("kitti_01_frames_000000-000050");
    let t = read_kitti(
        &k.join("poses/01.txt"),
        Some(&k.join("sequences/01/times.txt")),
    )
    .unwrap();
    assert_eq!(t.len(), 51);
    assert_eq!(
        t.poses[1].pose.t,
        Vector3::new(5.154656e-02, -2.424883e-02, 1.000725e+00)
    );
    let gt = read_euroc_states(
        &data.join("euroc_V1_01_easy_micro/mav0/state_groundtruth_estimate0/data.csv"),
    )
    .unwrap();
    assert_eq!(gt[0].t_ns, 1_403_715_274_302_142_976);
    assert_eq!(gt[0].bias_accel.y, 0.547666);
}

#[test]
fn a_control_character_in_a_field_stays_one_line_in_the_message() {
    // found by the mutation tests: a lone `\r` inside a csv field was echoed raw
    let e = err_of("1\r0,0,0,0,1,0,0,0\n", "gt.csv", read_euroc);
    assert!(
        e.ends_with("gt.csv:1: cannot parse time '1\\r0' (ns)"),
        "{e}"
    );
    let e = err_of("10,0,0\x01,0,1,0,0,0\n", "gt.csv", read_euroc);
    assert!(
        e.ends_with("gt.csv:1: cannot parse '0\\u{1}' as a number (3)"),
        "{e}"
    );
}
