//! Real camera calibrations, typed once for the tests of every crate (the camera models'
//! round trips and Jacobians, the factors' Jacobians, the calibration readers' expected values).
//!
//! Each value is the one in the file named by [`RealCamera::source`] (below `calib/` of the
//! data root); `calib`'s test `fixture_cameras_equal_their_source_files` checks that they agree.
//! Plain data (model by name), so that this crate depends on nothing.

/// One camera of a real calibration file.
#[derive(Clone, Copy, Debug)]
pub struct RealCamera {
    /// `dataset-camN-model`, e.g. `euroc-cam0-radtan`.
    pub label: &'static str,
    /// Model name as `camera::CameraModelKind::from_name` reads it.
    pub model: &'static str,
    /// Intrinsics in the order of `camera::CameraModelKind::param_names`.
    pub params: &'static [f64],
    pub width: u32,
    pub height: u32,
    /// The file (below the data root's `calib/`) and its camera index.
    pub source: (&'static str, usize),
}

/// EuRoC cam0 (OpenVINS's Kalibr file = the dataset's `sensor.yaml`).
pub const EUROC_CAM0_RADTAN: RealCamera = RealCamera {
    label: "euroc-cam0-radtan",
    model: "pinhole-radtan",
    params: &[
        458.654,
        457.296,
        367.215,
        248.375,
        -0.28340811,
        0.07395907,
        0.00019359,
        1.76187114e-05,
    ],
    width: 752,
    height: 480,
    source: ("openvins_euroc_mav/kalibr_imucam_chain.yaml", 0),
};

/// EuRoC cam1.
pub const EUROC_CAM1_RADTAN: RealCamera = RealCamera {
    label: "euroc-cam1-radtan",
    model: "pinhole-radtan",
    params: &[
        457.587,
        456.134,
        379.999,
        255.238,
        -0.28368365,
        0.07451284,
        -0.00010473,
        -3.55590700e-05,
    ],
    width: 752,
    height: 480,
    source: ("openvins_euroc_mav/kalibr_imucam_chain.yaml", 1),
};

/// TUM-VI 512 cam0, equidistant.
pub const TUMVI_CAM0_KB4: RealCamera = RealCamera {
    label: "tumvi-cam0-kb4",
    model: "kb4",
    params: &[
        190.97847715128717,
        190.9733070521226,
        254.93170605935475,
        256.8974428996504,
        0.0034823894022493434,
        0.0007150348452162257,
        -0.0020532361418706202,
        0.00020293673591811182,
    ],
    width: 512,
    height: 512,
    source: ("openvins_tum_vi/kalibr_imucam_chain.yaml", 0),
};

/// Intel RealSense T265 cam0 (Basalt's KB4 example).
pub const T265_CAM0_KB4: RealCamera = RealCamera {
    label: "t265-cam0-kb4",
    model: "kb4",
    params: &[
        286.60144163375526,
        286.4617087423328,
        422.2765876951761,
        395.2246466040553,
        -0.006762412326815424,
        0.045170283325720005,
        -0.043515167278210638,
        0.008374959821591333,
    ],
    width: 848,
    height: 800,
    source: ("basalt/t265_kb4_calib.json", 0),
};

/// EuRoC cam0 as a double-sphere camera (Basalt).
pub const EUROC_CAM0_DS: RealCamera = RealCamera {
    label: "euroc-cam0-ds",
    model: "ds",
    params: &[
        349.7560023050409,
        348.72454229977037,
        365.89440762590149,
        249.32995565708704,
        -0.2409573942178872,
        0.566996899163044,
    ],
    width: 752,
    height: 480,
    source: ("basalt/euroc_ds_calib.json", 0),
};

/// TUM-VI 512 cam0 as a double-sphere camera (Basalt).
pub const TUMVI_CAM0_DS: RealCamera = RealCamera {
    label: "tumvi-cam0-ds",
    model: "ds",
    params: &[
        158.28600034966976,
        158.2743455478755,
        254.96116578191652,
        256.8894394501779,
        -0.17213086034353242,
        0.5931177593944744,
    ],
    width: 512,
    height: 512,
    source: ("basalt/tumvi_512_ds_calib.json", 0),
};

/// EuRoC cam0 as an EUCM camera (Basalt).
pub const EUROC_CAM0_EUCM: RealCamera = RealCamera {
    label: "euroc-cam0-eucm",
    model: "eucm",
    params: &[
        460.76484651566466,
        459.4051018049483,
        365.8937161309615,
        249.33499869752444,
        0.5903365915227143,
        1.127468196965374,
    ],
    width: 752,
    height: 480,
    source: ("basalt/euroc_eucm_calib.json", 0),
};

/// TUM-VI 512 cam0 as an EUCM camera (Basalt).
pub const TUMVI_CAM0_EUCM: RealCamera = RealCamera {
    label: "tumvi-cam0-eucm",
    model: "eucm",
    params: &[
        191.14799836282188,
        191.13150963902817,
        254.9585771534443,
        256.88154645599445,
        0.6291060881178562,
        1.0418067381860867,
    ],
    width: 512,
    height: 512,
    source: ("basalt/tumvi_512_eucm_calib.json", 0),
};

/// Every fixture camera: each model at least once, on two or three rigs.
pub const ALL: [RealCamera; 8] = [
    EUROC_CAM0_RADTAN,
    EUROC_CAM1_RADTAN,
    TUMVI_CAM0_KB4,
    T265_CAM0_KB4,
    EUROC_CAM0_DS,
    TUMVI_CAM0_DS,
    EUROC_CAM0_EUCM,
    TUMVI_CAM0_EUCM,
];
