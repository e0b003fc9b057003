//! Readers on every shipped calibration file, write → load round trips, bad-input messages.

use crate::*;
use camera::CameraModelKind;
use std::path::PathBuf;

/// ../shared/data, or None (skip, with a note) when this checkout has no shared data; a failure
/// instead with `ROOTVIO_REQUIRE_DATA=1` (see [`shared_data::root`]).
#[track_caller]
fn data() -> Option<PathBuf> {
    shared_data::root()
}

fn assert_t_close(a: &SE3<f64>, b: &SE3<f64>, tol: f64, what: &str) {
    let d = a.inverse() * *b;
    assert!(
        d.r.log().norm() <= tol && d.t.norm() <= tol,
        "{what}: transforms differ by {:.2e} rad, {:.2e} m",
        d.r.log().norm(),
        d.t.norm()
    );
}

fn euroc_rig(d: &Path) -> Rig {
    let m = d.join("euroc_V1_01_easy_micro/mav0");
    load_euroc_sensor_yaml(
        &[&m.join("cam0/sensor.yaml"), &m.join("cam1/sensor.yaml")],
        Some(&m.join("imu0/sensor.yaml")),
    )
    .unwrap()
}

const EUROC_CAM0: &[f64] = shared_data::cameras::EUROC_CAM0_RADTAN.params;
const EUROC_CAM1: &[f64] = shared_data::cameras::EUROC_CAM1_RADTAN.params;

#[test]
fn euroc_sensor_yaml_loads_with_the_right_values() {
    let Some(d) = data() else { return };
    let rig = euroc_rig(&d);
    assert_eq!(rig.cameras.len(), 2);
    let c0 = &rig.cameras[0];
    assert_eq!(
        (c0.label.as_str(), c0.width, c0.height, c0.rate_hz),
        ("cam0", 752, 480, Some(20.0))
    );
    assert_eq!(c0.camera.kind(), CameraModelKind::PinholeRadtan);
    assert_eq!(c0.camera.params(), EUROC_CAM0);
    assert_eq!(rig.cameras[1].camera.params(), EUROC_CAM1);
    assert_eq!(
        c0.t_i_c.t,
        Vector3::new(-0.0216401454975, -0.064676986768, 0.00981073058949)
    );
    let r = c0.t_i_c.r.matrix();
    assert!(
        (r[(0, 1)] - -0.999880929698).abs() < 1e-11 && (r[(2, 2)] - 0.999660727178).abs() < 1e-11
    );
    let imu = rig.imu.unwrap();
    assert_eq!(imu.rate_hz, 200.0);
    assert_eq!(imu.noise.gyro_noise_density, 1.6968e-04);
    assert_eq!(imu.noise.gyro_random_walk, 1.9393e-05);
    assert_eq!(imu.noise.accel_noise_density, 2.0e-3);
    assert_eq!(imu.noise.accel_random_walk, 3.0e-3);
    assert_eq!(rig.time_offset_ns, 0);
}

#[test]
fn openvins_kalibr_files_load_and_agree_with_euroc() {
    let Some(d) = data() else { return };
    let c = d.join("calib/openvins_euroc_mav");
    let k = load_kalibr(
        &c.join("kalibr_imucam_chain.yaml"),
        Some(&c.join("kalibr_imu_chain.yaml")),
    )
    .unwrap();
    let e = euroc_rig(&d);
    assert_eq!(k.cameras.len(), 2);
    for (a, b) in k.cameras.iter().zip(&e.cameras) {
        assert_eq!(a.camera, b.camera);
        assert_eq!((a.width, a.height), (b.width, b.height));
        assert_t_close(&a.t_i_c, &b.t_i_c, 1e-15, &a.label);
        assert_eq!(a.rate_hz, None); // Kalibr has no camera rate
    }
    assert_eq!(k.imu, e.imu);

    // TUM-VI: equidistant (KB4), only T_cam_imu given.
    let c = d.join("calib/openvins_tum_vi");
    let t = load_kalibr(
        &c.join("kalibr_imucam_chain.yaml"),
        Some(&c.join("kalibr_imu_chain.yaml")),
    )
    .unwrap();
    let c0 = &t.cameras[0];
    assert_eq!(c0.camera.kind(), CameraModelKind::KannalaBrandt4);
    assert_eq!(c0.camera.params()[0], 190.97847715128717);
    assert_eq!(c0.camera.params()[7], 0.00020293673591811182);
    assert_eq!((c0.width, c0.height), (512, 512));
    // T_cam_imu's translation is p_IinC: t_i_c.inverse().t.
    assert!(
        (c0.t_i_c.inverse().t
            - Vector3::new(
                0.04727988224914392,
                -0.047443232143367084,
                -0.0681999605066297
            ))
        .norm()
            < 1e-15
    );
    let imu = t.imu.unwrap();
    assert_eq!(
        (
            imu.noise.accel_noise_density,
            imu.noise.gyro_random_walk,
            imu.rate_hz
        ),
        (0.0028, 2.2e-05, 200.0)
    );
    // The stream's copy adds the exact inverse T_imu_cam: both keys agree, same T_i_c.
    let s = d.join("streams/tumvi_room1_stereo/openvins/kalibr_imucam_chain.yaml");
    let both = load_kalibr(&s, None).unwrap();
    for (a, b) in both.cameras.iter().zip(&t.cameras) {
        assert_t_close(&a.t_i_c, &b.t_i_c, 1e-12, &a.label);
        assert_eq!(a.camera, b.camera);
    }
    assert!(both.imu.is_none());
}

#[test]
fn every_stream_yaml_loads() {
    let Some(d) = data() else { return };
    let mut n = 0;
    for entry in std::fs::read_dir(d.join("streams")).unwrap() {
        let dir = entry.unwrap().path();
        if !dir.is_dir() {
            continue;
        }
        for sub in [dir.clone(), dir.join("openvins")] {
            let chain = sub.join("kalibr_imucam_chain.yaml");
            let imu = sub.join("kalibr_imu_chain.yaml");
            if chain.exists() {
                let rig = load_kalibr(&chain, Some(&imu)).unwrap_or_else(|e| panic!("{e}"));
                assert!(!rig.cameras.is_empty());
                let rate = rig.imu.unwrap().rate_hz;
                assert!(rate == 400.0 || rate == 200.0, "{}: {rate}", imu.display());
                n += 1;
            }
            let init = sub.join("initial_calibration.yaml");
            if init.exists() {
                let rig = load_kalibr(&init, None).unwrap_or_else(|e| panic!("{e}"));
                // timeshift_cam_imu: 0.011227949407889194 s
                assert_eq!(rig.time_offset_ns, 11_227_949);
                assert_eq!(rig.cameras[0].camera.params()[0], 458.9568052237074);
                n += 1;
            }
            // The estimator config is not a camchain: a clear error, not a silent empty rig.
            let cfg = sub.join("estimator_config.yaml");
            if cfg.exists() {
                let e = load_kalibr(&cfg, None).unwrap_err().to_string();
                assert!(e.contains("estimator_config.yaml:4:"), "{e}");
            }
        }
    }
    assert!(n >= 8, "only {n} stream calibrations found");
    // Spot values: udel_gore_stereo, true calibration.
    let s = d.join("streams/udel_gore_stereo");
    let rig = load_kalibr(
        &s.join("kalibr_imucam_chain.yaml"),
        Some(&s.join("kalibr_imu_chain.yaml")),
    )
    .unwrap();
    assert_eq!(rig.cameras.len(), 2);
    assert_eq!(rig.cameras[1].camera.params(), EUROC_CAM1);
    let imu = rig.imu.unwrap();
    assert_eq!(
        (
            imu.noise.gyro_noise_density,
            imu.noise.accel_random_walk,
            imu.rate_hz
        ),
        (2.0e-4, 4.0e-4, 400.0)
    );
}

#[test]
fn every_basalt_calibration_loads() {
    let Some(d) = data() else { return };
    let b = d.join("calib/basalt");
    let ds = load_basalt_json(&b.join("euroc_ds_calib.json")).unwrap();
    assert_eq!(ds.cameras.len(), 2);
    assert_eq!(ds.cameras[0].camera.kind(), CameraModelKind::DoubleSphere);
    assert_eq!(ds.cameras[0].camera.params()[4], -0.2409573942178872);
    assert_eq!(ds.cameras[1].camera.params()[5], 0.5767008625037023);
    assert_eq!(
        ds.cameras[0].t_i_c.t,
        Vector3::new(
            -0.016774788924641534,
            -0.068938940687127,
            0.005139123188382424
        )
    );
    let imu = ds.imu.unwrap();
    assert_eq!(
        (
            imu.noise.accel_noise_density,
            imu.noise.gyro_noise_density,
            imu.noise.accel_random_walk,
            imu.noise.gyro_random_walk
        ),
        (0.016, 0.000282, 0.001, 0.0001)
    );
    let eucm = load_basalt_json(&b.join("euroc_eucm_calib.json")).unwrap();
    assert_eq!(eucm.cameras[0].camera.kind(), CameraModelKind::Eucm);
    assert_eq!(eucm.cameras[0].camera.params()[5], 1.127468196965374);
    let t265 = load_basalt_json(&b.join("t265_kb4_calib.json")).unwrap();
    assert_eq!(
        t265.cameras[0].camera.kind(),
        CameraModelKind::KannalaBrandt4
    );
    assert_eq!((t265.cameras[0].width, t265.cameras[0].height), (848, 800));
    assert_eq!(t265.time_offset_ns, 2124029);
    assert_eq!(t265.imu.unwrap().rate_hz, 200.23692673929952);
    for f in ["tumvi_512_ds_calib.json", "tumvi_512_eucm_calib.json"] {
        let r = load_basalt_json(&b.join(f)).unwrap();
        assert_eq!((r.cameras.len(), r.cameras[0].width), (2, 512));
    }
    // Basalt's camera rotation of EuRoC cam0 is the same as Kalibr's to calibration precision.
    let k = euroc_rig(&d);
    assert!(
        (ds.cameras[0].t_i_c.r.inverse() * k.cameras[0].t_i_c.r)
            .log()
            .norm()
            < 0.01
    );
    // The stream's Basalt file: undistorted pinhole.
    let p = load_basalt_json(&d.join("streams/udel_gore_stereo/basalt/basalt_calib.json")).unwrap();
    assert_eq!(
        p.cameras[0].camera.params(),
        vec![458.654, 457.296, 367.215, 248.375, 0.0, 0.0, 0.0, 0.0]
    );
    // Estimator configs are not calibrations.
    for f in [
        "euroc_config.json",
        "euroc_config_vo.json",
        "kitti_config.json",
        "tumvi_512_config.json",
    ] {
        let e = load_basalt_json(&b.join(f)).unwrap_err().to_string();
        assert!(
            e.contains(f) && e.contains("missing field `value0.T_imu_cam`"),
            "{e}"
        );
    }
}

/// Two rigs are equal: intrinsics, sizes, noise, offset bit for bit; transforms to `tol`.
fn assert_rigs_equal(a: &Rig, b: &Rig, tol: f64, with_rate: bool, what: &str) {
    assert_eq!(a.cameras.len(), b.cameras.len(), "{what}");
    for (x, y) in a.cameras.iter().zip(&b.cameras) {
        assert_eq!(x.camera, y.camera, "{what}");
        assert_eq!(
            (&x.label, x.width, x.height),
            (&y.label, y.width, y.height),
            "{what}"
        );
        if with_rate {
            assert_eq!(x.rate_hz, y.rate_hz, "{what}");
        }
        assert_t_close(&x.t_i_c, &y.t_i_c, tol, what);
    }
    assert_eq!(a.imu, b.imu, "{what}");
    assert_eq!(a.time_offset_ns, b.time_offset_ns, "{what}");
}

fn round_trips(rig: &Rig, what: &str) {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    // Transforms pass through a rotation matrix or a normalized quaternion: a few ulps.
    let tol = 4.0 * f64::EPSILON;
    write_kalibr(rig, &p("camchain.yaml"), &p("imu.yaml")).unwrap();
    let k = load_kalibr(&p("camchain.yaml"), Some(&p("imu.yaml"))).unwrap();
    assert_rigs_equal(rig, &k, tol, true, &format!("{what} Kalibr"));
    write_basalt_json(rig, &p("calib.json")).unwrap();
    let b = load_basalt_json(&p("calib.json")).unwrap();
    assert_rigs_equal(rig, &b, tol, false, &format!("{what} Basalt")); // Basalt has no camera rate
    let mut cams = vec![];
    for (i, c) in rig.cameras.iter().enumerate() {
        std::fs::create_dir_all(p(&c.label)).unwrap();
        let f = p(&c.label).join("sensor.yaml");
        write_euroc_sensor_yaml(c, &f).unwrap();
        cams.push(f);
        assert!(c.label == format!("cam{i}"));
    }
    write_euroc_imu_sensor_yaml(rig.imu.as_ref().unwrap(), &p("imu0.yaml")).unwrap();
    let refs: Vec<&Path> = cams.iter().map(PathBuf::as_path).collect();
    let e = load_euroc_sensor_yaml(&refs, Some(&p("imu0.yaml"))).unwrap();
    let mut expected = rig.clone();
    expected.time_offset_ns = 0; // sensor.yaml has no time offset
    assert_rigs_equal(&expected, &e, tol, true, &format!("{what} EuRoC"));
}

#[test]
fn euroc_calibration_round_trips_through_every_format() {
    let Some(d) = data() else { return };
    round_trips(&euroc_rig(&d), "euroc");
}

#[test]
fn every_model_round_trips() {
    let t = SE3::exp(&nalgebra::Vector6::new(0.01, -0.02, 0.03, 0.4, -1.2, 2.0));
    let rig = |kind: CameraModelKind, p: &[f64]| Rig {
        cameras: vec![
            CameraCalib {
                label: "cam0".into(),
                camera: Camera::from_params(kind, p).unwrap(),
                width: 640,
                height: 480,
                t_i_c: t,
                rate_hz: Some(30.0),
            },
            CameraCalib {
                label: "cam1".into(),
                camera: Camera::from_params(kind, p).unwrap(),
                width: 641,
                height: 481,
                t_i_c: t.inverse(),
                rate_hz: None,
            },
        ],
        imu: Some(ImuCalib {
            noise: imu::ImuNoise::SIM_DEFAULT,
            rate_hz: 400.0,
        }),
        time_offset_ns: -1_234_567,
    };
    let mut r = rig(CameraModelKind::PinholeRadtan, EUROC_CAM0);
    round_trips(&r, "radtan");
    r.cameras[0].camera = Camera::from_params(
        CameraModelKind::PinholeRadtan,
        &[400.0, 401.0, 320.1, 240.2, 0.0, 0.0, 0.0, 0.0],
    )
    .unwrap();
    round_trips(&r, "pinhole");
    round_trips(
        &rig(
            CameraModelKind::KannalaBrandt4,
            &[190.9, 190.8, 254.9, 256.8, 0.0034, 0.0007, -0.002, 0.0002],
        ),
        "kb4",
    );
    round_trips(
        &rig(
            CameraModelKind::DoubleSphere,
            &[349.7, 348.7, 365.8, 249.3, -0.24, 0.567],
        ),
        "ds",
    );
    round_trips(
        &rig(
            CameraModelKind::Eucm,
            &[460.7, 459.4, 365.8, 249.3, 0.59, 1.127],
        ),
        "eucm",
    );
}

/// Writes `text` to a temp file named `name` and returns (dir guard, path).
fn temp(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    (dir, p)
}

const CAM: &str = "cam0:\n  T_imu_cam:\n    - [1.0, 0.0, 0.0, 0.1]\n    - [0.0, 1.0, 0.0, 0.2]\n    - [0.0, 0.0, 1.0, 0.3]\n    - [0.0, 0.0, 0.0, 1.0]\n  camera_model: pinhole\n  distortion_model: radtan\n  distortion_coeffs: [0.1, 0.01, 0.0, 0.0]\n  intrinsics: [400.0, 400.0, 320.0, 240.0]\n  resolution: [640, 480]\n";

#[test]
fn t_cam_imu_and_t_imu_cam_must_agree() {
    let ok = CAM.replace(
        "  camera_model",
        "  T_cam_imu:\n    - [1.0, 0.0, 0.0, -0.1]\n    - [0.0, 1.0, 0.0, -0.2]\n    - [0.0, 0.0, 1.0, -0.3]\n    - [0.0, 0.0, 0.0, 1.0]\n  camera_model",
    );
    let (_d, p) = temp("chain.yaml", &ok);
    let rig = load_kalibr(&p, None).unwrap();
    assert_eq!(rig.cameras[0].t_i_c.t, Vector3::new(0.1, 0.2, 0.3));
    // Only T_cam_imu: its inverse.
    let only = ok.replace("T_imu_cam", "T_unused");
    let (_d, p) = temp("chain.yaml", &only);
    assert_eq!(
        load_kalibr(&p, None).unwrap().cameras[0].t_i_c.t,
        Vector3::new(0.1, 0.2, 0.3)
    );
    // Sign error (T_cam_imu = T_imu_cam, a common mistake): caught.
    let bad = ok.replace("-0.1]", "0.1]");
    let (_d, p) = temp("chain.yaml", &bad);
    let e = load_kalibr(&p, None).unwrap_err().to_string();
    assert!(
        e.contains("chain.yaml:") && e.contains("cam0.T_cam_imu") && e.contains("not inverses"),
        "{e}"
    );
}

fn err_kalibr(text: &str) -> String {
    let (_d, p) = temp("camchain.yaml", text);
    load_kalibr(&p, None).unwrap_err().to_string()
}

#[test]
fn bad_kalibr_inputs_give_clear_errors() {
    // Unknown camera model / distortion: named, never defaulted.
    let e = err_kalibr(&CAM.replace("camera_model: pinhole", "camera_model: omni"));
    assert!(
        e.contains("camchain.yaml:7: field `cam0.camera_model`: unsupported camera model `omni`"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace("distortion_model: radtan", "distortion_model: fov"));
    assert!(
        e.contains("field `cam0.distortion_model`: unsupported camera model `pinhole-fov`"),
        "{e}"
    );
    // Missing field.
    let e = err_kalibr(&CAM.replace("  intrinsics: [400.0, 400.0, 320.0, 240.0]\n", ""));
    assert!(
        e.contains("camchain.yaml") && e.contains("missing field `cam0.intrinsics`"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace("  distortion_coeffs: [0.1, 0.01, 0.0, 0.0]\n", ""));
    assert!(e.contains("missing field `cam0.distortion_coeffs`"), "{e}");
    let e = err_kalibr(&CAM.replace("T_imu_cam", "T_other"));
    assert!(
        e.contains("missing field `cam0.T_cam_imu (or T_imu_cam)`"),
        "{e}"
    );
    // Malformed YAML: file and line.
    let e = err_kalibr(&CAM.replace(
        "  resolution: [640, 480]",
        "  resolution: [640, 480\n  foo: 1",
    ));
    assert!(
        e.contains("camchain.yaml:") && e.contains("malformed YAML"),
        "{e}"
    );
    // Wrong type: line, column and the field.
    let e = err_kalibr(&CAM.replace("[400.0, 400.0, 320.0, 240.0]", "[400.0, abc, 320.0, 240.0]"));
    assert!(
        e.contains("camchain.yaml:10:") && e.contains("near field `intrinsics`"),
        "{e}"
    );
    // Wrong counts and values.
    let e = err_kalibr(&CAM.replace("[0.1, 0.01, 0.0, 0.0]", "[0.1, 0.01, 0.0, 0.0, 0.001]"));
    assert!(
        e.contains("field `cam0.distortion_coeffs`: expected 4 values for pinhole/radtan, got 5"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace(
        "[400.0, 400.0, 320.0, 240.0]",
        "[400.0, -400.0, 320.0, 240.0]",
    ));
    assert!(
        e.contains("cam0.intrinsics") && e.contains("fy = -400"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace("    - [0.0, 1.0, 0.0, 0.2]", "    - [0.0, 1.1, 0.0, 0.2]"));
    assert!(
        e.contains("cam0.T_imu_cam") && e.contains("not a rotation"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace("    - [0.0, 0.0, 0.0, 1.0]", "    - [0.0, 0.0, 1.0]"));
    assert!(e.contains("cam0.T_imu_cam") && e.contains("4×4"), "{e}");
    // Per-camera time offsets must agree.
    let two = format!(
        "{CAM}  timeshift_cam_imu: 0.001\n{}",
        CAM.replace("cam0:", "cam1:")
    );
    let e = err_kalibr(&two);
    assert!(
        e.contains("cam1.timeshift_cam_imu") && e.contains("differs from cam0"),
        "{e}"
    );
    let gap = CAM.replace("cam0:", "cam1:");
    assert!(err_kalibr(&gap).contains("without gaps"));
    // Unreadable file.
    let e = load_kalibr(Path::new("/nonexistent/camchain.yaml"), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("/nonexistent/camchain.yaml: cannot read"),
        "{e}"
    );
    // The OpenCV directive with a comment is accepted, and lines still match.
    let (_d, p) = temp("c.yaml", &format!("%YAML:1.0 # OpenCV\n{CAM}"));
    assert!(load_kalibr(&p, None).is_ok());
    let (_d, p) = temp(
        "c.yaml",
        &format!(
            "%YAML:1.0\n{}",
            CAM.replace("camera_model: pinhole", "camera_model: omni")
        ),
    );
    assert!(
        load_kalibr(&p, None)
            .unwrap_err()
            .to_string()
            .contains("c.yaml:8:")
    );
}

#[test]
fn bad_imu_inputs_give_clear_errors() {
    let imu = "%YAML:1.0\nimu0:\n  accelerometer_noise_density: 2.0e-3\n  accelerometer_random_walk: 3.0e-3\n  gyroscope_noise_density: 1.6968e-04\n  gyroscope_random_walk: 1.9393e-05\n  update_rate: 200.0\n  Tw:\n    - [1.0, 0.0, 0.0]\n    - [0.0, 1.0, 0.0]\n    - [0.0, 0.0, 1.0]\n";
    let (_d, cam) = temp("cam.yaml", CAM);
    let run = |text: &str| {
        let (_d, p) = temp("imu.yaml", text);
        load_kalibr(&cam, Some(&p))
            .map(|r| r.imu.unwrap())
            .map_err(|e| e.to_string())
    };
    assert_eq!(run(imu).unwrap().rate_hz, 200.0);
    let e = run(&imu.replace("  update_rate: 200.0\n", "")).unwrap_err();
    assert!(
        e.contains("imu.yaml") && e.contains("missing field `imu0.update_rate`"),
        "{e}"
    );
    let e = run(&imu.replace("[0.0, 1.0, 0.0]", "[0.0, 1.01, 0.0]")).unwrap_err();
    assert!(
        e.contains("imu.yaml:9: field `imu0.Tw`: must be identity"),
        "{e}"
    );
    let e = run(&imu.replace("2.0e-3", "-2.0e-3")).unwrap_err();
    assert!(
        e.contains("imu0.accelerometer_noise_density") && e.contains("≥ 0"),
        "{e}"
    );
    let e = run(&imu.replace("imu0:", "imu1:")).unwrap_err();
    assert!(
        e.contains("field `imu1`") && e.contains("exactly one IMU"),
        "{e}"
    );
}

#[test]
fn bad_euroc_and_basalt_inputs_give_clear_errors() {
    let Some(d) = data() else { return };
    let cam0 =
        std::fs::read_to_string(d.join("euroc_V1_01_easy_micro/mav0/cam0/sensor.yaml")).unwrap();
    let run = |text: &str| {
        let (_d, p) = temp("sensor.yaml", text);
        load_euroc_sensor_yaml(&[&p], None).map_err(|e| e.to_string())
    };
    assert!(run(&cam0).is_ok());
    // OpenCV's matrix tag is accepted.
    assert!(run(&cam0.replace("T_BS:\n", "T_BS: !!opencv-matrix\n")).is_ok());
    let e = run(&cam0.replace("radial-tangential", "fov")).unwrap_err();
    assert!(
        e.contains(
            "sensor.yaml:20: field `distortion_model`: unsupported camera model `pinhole-fov`"
        ),
        "{e}"
    );
    let e = run(&cam0.replace("resolution:", "resolution_x:")).unwrap_err();
    assert!(e.contains("missing field `resolution`"), "{e}");
    let e = run(&cam0.replace("  rows: 4\n", "")).unwrap_err();
    assert!(e.contains("missing field `T_BS.rows`"), "{e}");
    let e = run(&cam0.replace("sensor_type: camera", "sensor_type: imu")).unwrap_err();
    assert!(
        e.contains("field `sensor_type`: expected `camera`, got `imu`"),
        "{e}"
    );
    let e = run(&cam0.replace("0.0, 0.0, 0.0, 1.0]", "0.0, 0.0, 1.0]")).unwrap_err();
    assert!(e.contains("T_BS.data") && e.contains("15 values"), "{e}");

    let json = std::fs::read_to_string(d.join("calib/basalt/euroc_ds_calib.json")).unwrap();
    let run = |text: &str| {
        let (_d, p) = temp("calib.json", text);
        load_basalt_json(&p).map_err(|e| e.to_string())
    };
    assert!(run(&json).is_ok());
    let e = run(&json.replacen("\"ds\"", "\"ucm\"", 1)).unwrap_err();
    assert!(
        e.contains(
            "calib.json: field `value0.intrinsics[0].camera_type`: unsupported camera model `ucm`"
        ),
        "{e}"
    );
    let e = run(&json.replacen("\"xi\"", "\"chi\"", 1)).unwrap_err();
    assert!(
        e.contains("missing field `value0.intrinsics[0].intrinsics.xi`"),
        "{e}"
    );
    let e = run(&json.replacen("\"qw\"", "\"qq\"", 1)).unwrap_err();
    assert!(e.contains("missing field `value0.T_imu_cam[0].qw`"), "{e}");
    let e = run(&json.replacen("\"fx\": 349.7560023050409,", "\"fx\": 349.7560023050409", 1))
        .unwrap_err();
    assert!(
        e.contains("calib.json:28:") && e.contains("malformed JSON"),
        "{e}"
    );
    let e = run(&json.replacen(
        "[\n            0.016,\n            0.016",
        "[\n            0.016,\n            0.017",
        1,
    ))
    .unwrap_err();
    assert!(
        e.contains("value0.accel_noise_std") && e.contains("isotropic"),
        "{e}"
    );
}

/// The shared camera fixtures (`shared_data::cameras`) are the values of the files they cite.
#[test]
fn fixture_cameras_equal_their_source_files() {
    let Some(d) = data() else { return };
    for c in shared_data::cameras::ALL {
        let (file, i) = c.source;
        let path = d.join("calib").join(file);
        let rig = if file.ends_with(".json") {
            load_basalt_json(&path)
        } else {
            load_kalibr(&path, None)
        }
        .unwrap_or_else(|e| panic!("{}: {e}", c.label));
        let cam = &rig.cameras[i];
        assert_eq!(cam.camera.kind().name(), c.model, "{}", c.label);
        assert_eq!(cam.camera.params(), c.params, "{}", c.label);
        assert_eq!((cam.width, cam.height), (c.width, c.height), "{}", c.label);
    }
}

#[test]
fn huge_or_zero_resolutions_are_refused_by_every_reader() {
    let big = CAM.replace("[640, 480]", "[100000, 100000]");
    let e = err_kalibr(&big);
    assert!(
        e.contains("camchain.yaml:")
            && e.contains("cam0.resolution")
            && e.contains("at most 16384"),
        "{e}"
    );
    let e = err_kalibr(&CAM.replace("[640, 480]", "[640, 0]"));
    assert!(e.contains("expected [width, height] > 0"), "{e}");
    assert!(err_kalibr(&CAM.replace("[640, 480]", "[16385, 480]")).contains("at most 16384"));
    // the same rig written as EuRoC sensor.yaml and Basalt JSON (the writers do not check)
    let (_d, p) = temp("chain.yaml", CAM);
    let mut rig = load_kalibr(&p, None).unwrap();
    rig.cameras[0].width = 100_000;
    rig.imu = Some(ImuCalib {
        noise: imu::ImuNoise::SIM_DEFAULT,
        rate_hz: 200.0,
    });
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("sensor.yaml");
    write_euroc_sensor_yaml(&rig.cameras[0], &yaml).unwrap();
    let e = load_euroc_sensor_yaml(&[&yaml], None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sensor.yaml") && e.contains("`resolution`") && e.contains("at most 16384"),
        "{e}"
    );
    let json = dir.path().join("calib.json");
    write_basalt_json(&rig, &json).unwrap();
    let e = load_basalt_json(&json).unwrap_err().to_string();
    assert!(
        e.contains("calib.json")
            && e.contains("value0.resolution[0]")
            && e.contains("at most 16384"),
        "{e}"
    );
}

#[test]
fn load_any_tells_basalt_json_by_name_or_content() {
    let Some(d) = data() else { return };
    let json = d.join("calib/basalt/euroc_ds_calib.json");
    let want = load_basalt_json(&json).unwrap();
    // Basalt JSON under a YAML name: read as JSON, not "malformed YAML"
    let (_t, p) = temp("calib.yaml", &std::fs::read_to_string(&json).unwrap());
    assert!(is_basalt_json(&p).unwrap());
    assert_eq!(load_any(&p, None).unwrap(), want);
    assert_eq!(load_any(&json, None).unwrap(), want);
    // a Kalibr IMU file does not go with it
    let imu = d.join("calib/openvins_euroc_mav/kalibr_imu_chain.yaml");
    let e = load_any(&p, Some(&imu)).unwrap_err().to_string();
    assert!(
        e.contains("kalibr_imu_chain.yaml") && e.contains("calib.yaml is Basalt JSON"),
        "{e}"
    );
    // Kalibr still loads, with its IMU file
    let chain = d.join("calib/openvins_euroc_mav/kalibr_imucam_chain.yaml");
    assert!(!is_basalt_json(&chain).unwrap());
    assert_eq!(
        load_any(&chain, Some(&imu)).unwrap(),
        load_kalibr(&chain, Some(&imu)).unwrap()
    );
}

#[test]
fn a_file_that_is_not_utf8_names_the_line_and_column_of_the_bad_byte() {
    // found by the mutation tests: "stream did not contain valid UTF-8" named no line
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("kalibr_imucam_chain.yaml");
    std::fs::write(&p, b"cam0:\n  camera_model: pin\xffhole\n").unwrap();
    let e = load_kalibr(&p, None).unwrap_err().to_string();
    assert_eq!(
        e,
        format!("{}:2:20: malformed text: invalid UTF-8", p.display())
    );
    let j = d.path().join("calib.json");
    std::fs::write(&j, b"{\"value0\": \xc3}").unwrap();
    let e = load_basalt_json(&j).unwrap_err().to_string();
    assert_eq!(
        e,
        format!("{}:1:12: malformed text: invalid UTF-8", j.display())
    );
}

#[test]
fn a_control_character_near_a_syntax_error_stays_one_line_in_the_message() {
    // found by the mutation tests: `%YAML` with a bit flipped to `%YA\rL` was quoted raw as
    // the key near the error
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("sensor.yaml");
    std::fs::write(&p, "%YA\rL:1.0\ncamera_model: pinhole\n").unwrap();
    let e = load_euroc_sensor_yaml(&[&p], None).unwrap_err().to_string();
    assert!(!e.chars().any(char::is_control), "{e:?}");
    assert!(e.contains("sensor.yaml:2:"), "{e}");
    let j = d.path().join("calib.json");
    let text = std::fs::read_to_string(data_or_sim_json(d.path())).unwrap();
    std::fs::write(&j, text.replace("\"pinhole\"", "\"pin\\nhole\"")).unwrap();
    let e = load_basalt_json(&j).unwrap_err().to_string();
    assert!(
        !e.chars().any(char::is_control) && e.contains("`pin\\nhole`"),
        "{e:?}"
    );
}

/// A Basalt JSON with a pinhole camera, written into `dir`.
fn data_or_sim_json(dir: &Path) -> PathBuf {
    let cam = CameraCalib {
        label: "cam0".into(),
        camera: Camera::from_params(
            CameraModelKind::PinholeRadtan,
            &[400.0, 400.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0],
        )
        .unwrap(),
        width: 640,
        height: 480,
        t_i_c: SE3::identity(),
        rate_hz: None,
    };
    let rig = Rig {
        cameras: vec![cam],
        imu: None,
        time_offset_ns: 0,
    };
    let p = dir.join("written.json");
    write_basalt_json(&rig, &p).unwrap();
    p
}
