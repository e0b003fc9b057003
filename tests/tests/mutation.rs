//! Mutation testing of every reader (issue 16 item 2): EuRoC/TUM-VI, KITTI, MCAP, measurement
//! streams, calibration YAML (Kalibr, EuRoC sensor.yaml) and JSON (Basalt), trajectory files.
//!
//! Each format runs seeded mutations (see `rootvio_tests::mutate`) of simulated inputs (always)
//! and of the real excerpts in `../shared/data` (when present; required with
//! `ROOTVIO_REQUIRE_DATA=1`). A case passes when the reader neither panics (in any thread) nor
//! runs past the time bound, and every error and warning it prints is one line naming the file.
//! File-level rejections without a line or message index are listed (`--nocapture`) for review.
//!
//! CI runs 250 cases per format. The benchmark-style run of the note:
//! `ROOTVIO_MUTATION_CASES=10000 cargo test --release --test mutation -- --nocapture --test-threads 1`
//! (prints the table). `ROOTVIO_MUTATION_SEED` changes the base seed; a violation prints the
//! case's `ROOTVIO_MUTATION_REPLAY=<format>:<case index>`, which reruns only that case.

use datasets::{Dataset, OpenOptions};
use rootvio_tests::mutate::{self, Fixture, Kind, Mutable, ReadFn, Stats, Verdict};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

const CI_CASES: usize = 250;
const TIMEOUT: Duration = Duration::from_secs(5);

fn cases() -> usize {
    std::env::var(mutate::CASES_VAR)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(CI_CASES)
}

fn base_seed() -> u64 {
    std::env::var(mutate::SEED_VAR)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed_2026)
}

fn work() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("mutation-{}", std::process::id()))
}

fn text(rel: &str, weight: u32) -> Mutable {
    Mutable {
        rel: rel.into(),
        kind: Kind::Text,
        weight,
    }
}

fn bin(rel: &str, kind: Kind, weight: u32) -> Mutable {
    Mutable {
        rel: rel.into(),
        kind,
        weight,
    }
}

// ---------------------------------------------------------------- readers

/// `validate` (lint: every message checked), then `open` and the whole measurement stream.
fn read_dataset(root: &Path) -> Verdict {
    let opts = OpenOptions::default();
    let mut v = Verdict::default();
    let rep = datasets::validate(root, &opts);
    v.messages.extend(rep.errors.iter().map(|e| e.to_string()));
    v.messages
        .extend(rep.faults.first().iter().map(|f| f.error.to_string()));
    match Dataset::open_with(root, &opts) {
        Err(e) => v.errors.push(e.to_string()),
        Ok(ds) => {
            v.messages
                .extend(ds.faults().first().iter().map(|f| f.error.to_string()));
            match ds.measurements() {
                Err(e) => v.errors.push(e.to_string()),
                Ok(mut m) => {
                    for item in m.by_ref() {
                        if let Err(e) = item {
                            v.errors.push(e.to_string());
                            break;
                        }
                    }
                    v.messages.extend(m.warnings());
                }
            }
        }
    }
    v
}

fn push<T, E: std::fmt::Display>(v: &mut Verdict, r: Result<T, E>) -> Option<T> {
    match r {
        Ok(x) => Some(x),
        Err(e) => {
            v.errors.push(e.to_string());
            None
        }
    }
}

/// Kalibr camchain (+ IMU chain) beside each other in `root`.
fn read_kalibr(root: &Path) -> Verdict {
    let mut v = Verdict::default();
    let imu = root.join("kalibr_imu_chain.yaml");
    let imu = imu.is_file().then_some(imu);
    push(
        &mut v,
        calib::load_kalibr(&root.join("kalibr_imucam_chain.yaml"), imu.as_deref()),
    );
    v
}

/// EuRoC `camN/sensor.yaml` (+ `imu0/sensor.yaml`).
fn read_euroc_yaml(root: &Path) -> Verdict {
    let mut v = Verdict::default();
    let cams: Vec<PathBuf> = (0..)
        .map(|k| root.join(format!("cam{k}/sensor.yaml")))
        .take_while(|p| p.parent().is_some_and(Path::is_dir))
        .collect();
    let refs: Vec<&Path> = cams.iter().map(PathBuf::as_path).collect();
    let imu = root.join("imu0/sensor.yaml");
    push(
        &mut v,
        calib::load_euroc_sensor_yaml(&refs, imu.is_dir().then_some(imu.as_path())),
    );
    v
}

fn read_basalt(root: &Path) -> Verdict {
    let mut v = Verdict::default();
    push(&mut v, calib::load_basalt_json(&root.join("calib.json")));
    v
}

/// Every trajectory reader on the files of `root` that it reads.
fn read_trajectories(root: &Path) -> Verdict {
    let mut v = Verdict::default();
    let f = |n: &str| Some(root.join(n)).filter(|p| p.exists());
    if let Some(p) = f("traj.tum") {
        push(&mut v, trajectory::read_tum(&p));
        push(&mut v, trajectory::read_auto(&p));
    }
    if let Some(p) = f("gt.csv") {
        push(&mut v, trajectory::read_euroc(&p));
        push(&mut v, trajectory::read_euroc_states(&p));
        push(&mut v, trajectory::read_auto(&p));
    }
    if let Some(p) = f("poses.txt") {
        let times = root.join("times.txt");
        push(&mut v, trajectory::read_kitti(&p, Some(&times)));
        push(&mut v, trajectory::read_kitti_at_rate(&p, 10.0));
    }
    if let Some(p) = f("traj_estimate.txt") {
        push(&mut v, trajectory::read_openvins(&p));
        push(&mut v, trajectory::read_auto(&p));
        if let Some(c) = f("traj_estimate_cov.txt") {
            push(&mut v, trajectory::read_openvins_cov6(&c));
        }
    }
    if let (Some(t), Some(c)) = (f("tum_for_cov.txt"), f("cov6.txt")) {
        push(&mut v, trajectory::read_tum_with_cov6(&t, &c));
    }
    v
}

fn reader(f: fn(&Path) -> Verdict) -> ReadFn {
    Arc::new(f)
}

// ---------------------------------------------------------------- fixtures

/// A rig like `rig` with every camera scaled down by `div` (cheap images to render and decode).
fn shrink(mut rig: calib::Rig, div: u32) -> calib::Rig {
    for c in &mut rig.cameras {
        let mut p = c.camera.params();
        for x in p.iter_mut().take(4) {
            *x /= div as f64;
        }
        c.camera = camera::Camera::from_params(c.camera.kind(), &p).expect("scaled camera");
        c.width /= div;
        c.height /= div;
    }
    rig
}

fn simulate(format: sim::OutputFormat, dur: f64, rig: Option<calib::Rig>, out: &Path) {
    let mut cfg = sim::SimConfig::new(format);
    cfg.duration_s = Some(dur);
    cfg.seed = 11;
    cfg.rig = rig;
    sim::simulate(&cfg, out, &|_, _| {}).expect("simulate");
}

/// The first `n` lines of `src` into `dst`.
fn head(src: &Path, dst: &Path, n: usize) {
    let t = std::fs::read_to_string(src).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
    let mut out: String = t.split_inclusive('\n').take(n).collect();
    if !out.ends_with('\n') {
        out.push('\n');
    }
    std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
    std::fs::write(dst, out).unwrap();
}

fn copy(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
    std::fs::copy(src, dst).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
}

fn link(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
    std::os::unix::fs::symlink(src, dst).unwrap();
}

/// Keeps the first `frames` rows of an EuRoC camera csv, links their images.
fn euroc_cam(src: &Path, dst: &Path, frames: usize) {
    head(&src.join("data.csv"), &dst.join("data.csv"), frames + 1);
    copy(&src.join("sensor.yaml"), &dst.join("sensor.yaml"));
    let rows = std::fs::read_to_string(dst.join("data.csv")).unwrap();
    for l in rows.lines().filter(|l| !l.starts_with('#')) {
        let name = l.split(',').nth(1).unwrap().trim();
        link(&src.join("data").join(name), &dst.join("data").join(name));
    }
}

struct All {
    euroc: Vec<Fixture>,
    kitti: Vec<Fixture>,
    mcap: Vec<Fixture>,
    stream: Vec<Fixture>,
    yaml: Vec<Fixture>,
    json: Vec<Fixture>,
    traj: Vec<Fixture>,
    scratch: PathBuf,
}

fn fixture(name: &str, root: PathBuf, files: Vec<Mutable>, read: ReadFn, ok: bool) -> Fixture {
    for m in &files {
        assert!(
            root.join(&m.rel).is_file(),
            "fixture {name}: {} missing",
            root.join(&m.rel).display()
        );
    }
    Fixture {
        name: name.into(),
        root,
        files,
        read,
        baseline_ok: ok,
        share: 1,
    }
}

fn euroc_files(cams: usize, gt: bool) -> Vec<Mutable> {
    let mut v = Vec::new();
    for k in 0..cams {
        v.push(text(&format!("mav0/cam{k}/data.csv"), 6));
        v.push(text(&format!("mav0/cam{k}/sensor.yaml"), 4));
    }
    v.push(text("mav0/imu0/data.csv", 8));
    v.push(text("mav0/imu0/sensor.yaml", 2));
    if gt {
        v.push(text("mav0/state_groundtruth_estimate0/data.csv", 3));
    }
    v
}

fn with_pngs(mut v: Vec<Mutable>, root: &Path, dirs: &[&str]) -> Vec<Mutable> {
    // one image per camera may be mutated (the decode path), in a few cases only
    for d in dirs {
        let mut pngs: Vec<PathBuf> = std::fs::read_dir(root.join(d))
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "png"))
            .collect();
        pngs.sort();
        if let Some(p) = pngs.first() {
            let rel = p.strip_prefix(root).unwrap();
            v.push(bin(rel.to_str().unwrap(), Kind::Png, 1));
        }
    }
    v
}

fn traj_files(root: &Path) -> Vec<Mutable> {
    [
        "traj.tum",
        "gt.csv",
        "poses.txt",
        "times.txt",
        "traj_estimate.txt",
        "traj_estimate_cov.txt",
        "tum_for_cov.txt",
        "cov6.txt",
    ]
    .iter()
    .filter(|n| root.join(n).is_file())
    .map(|n| text(n, 1))
    .collect()
}

fn setup() -> &'static All {
    static ALL: OnceLock<All> = OnceLock::new();
    ALL.get_or_init(|| {
        let w = work();
        // folders of earlier runs whose process is gone (a test process cannot clean up after
        // its statics)
        if let Ok(rd) = std::fs::read_dir(env!("CARGO_TARGET_TMPDIR")) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(pid) = name.strip_prefix("mutation-")
                    && !Path::new("/proc").join(pid).exists()
                    && Path::new("/proc/self").exists()
                {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let _ = std::fs::remove_dir_all(&w);
        std::fs::create_dir_all(&w).unwrap();
        let fx = w.join("fixtures");
        let mut all = All {
            euroc: vec![],
            kitti: vec![],
            mcap: vec![],
            stream: vec![],
            yaml: vec![],
            json: vec![],
            traj: vec![],
            scratch: w.join("cases"),
        };
        std::fs::create_dir_all(&all.scratch).unwrap();
        let noise = imu::ImuNoise::SIM_DEFAULT;
        let small_euroc = shrink(sim::rigs::euroc_rig(20.0, 200.0, noise), 8);
        let small_kitti = shrink(sim::rigs::kitti_rig(10.0, 100.0, noise), 8);

        // ---- simulated
        let d = fx.join("euroc-sim");
        simulate(sim::OutputFormat::Euroc, 0.3, Some(small_euroc.clone()), &d);
        let files = with_pngs(euroc_files(2, true), &d, &["mav0/cam0/data"]);
        all.euroc
            .push(fixture("sim", d.clone(), files, reader(read_dataset), true));
        let y = fx.join("euroc-yaml-sim");
        for k in 0..2 {
            copy(
                &d.join(format!("mav0/cam{k}/sensor.yaml")),
                &y.join(format!("cam{k}/sensor.yaml")),
            );
        }
        copy(
            &d.join("mav0/imu0/sensor.yaml"),
            &y.join("imu0/sensor.yaml"),
        );
        let files = vec![
            text("cam0/sensor.yaml", 2),
            text("cam1/sensor.yaml", 2),
            text("imu0/sensor.yaml", 1),
        ];
        all.yaml.push(fixture(
            "sim-euroc-sensor",
            y,
            files,
            reader(read_euroc_yaml),
            true,
        ));

        let d = fx.join("kitti-sim");
        simulate(sim::OutputFormat::Kitti, 0.4, Some(small_kitti), &d);
        let files = with_pngs(
            vec![
                text("sequences/00/times.txt", 4),
                text("sequences/00/calib.txt", 4),
                text("poses/00.txt", 2),
            ],
            &d,
            &["sequences/00/image_0"],
        );
        all.kitti
            .push(fixture("sim", d.clone(), files, reader(read_dataset), true));
        let t = fx.join("traj-sim-kitti");
        copy(&d.join("poses/00.txt"), &t.join("poses.txt"));
        copy(&d.join("sequences/00/times.txt"), &t.join("times.txt"));
        let files = traj_files(&t);
        all.traj.push(fixture(
            "sim-kitti",
            t,
            files,
            reader(read_trajectories),
            true,
        ));

        let d = fx.join("stream-sim");
        simulate(sim::OutputFormat::Stream, 0.5, None, &d);
        let files = vec![
            text("cam0/features.csv", 6),
            text("cam1/features.csv", 4),
            text("imu0/data.csv", 6),
            text("state_groundtruth_estimate0/data.csv", 2),
            text("kalibr_imucam_chain.yaml", 3),
            text("kalibr_imu_chain.yaml", 2),
        ];
        all.stream
            .push(fixture("sim", d.clone(), files, reader(read_dataset), true));
        let k = fx.join("kalibr-sim");
        copy(
            &d.join("kalibr_imucam_chain.yaml"),
            &k.join("kalibr_imucam_chain.yaml"),
        );
        copy(
            &d.join("kalibr_imu_chain.yaml"),
            &k.join("kalibr_imu_chain.yaml"),
        );
        let files = vec![
            text("kalibr_imucam_chain.yaml", 3),
            text("kalibr_imu_chain.yaml", 1),
        ];
        all.yaml
            .push(fixture("sim-kalibr", k, files, reader(read_kalibr), true));
        // trajectories from the simulated ground truth
        let t = fx.join("traj-sim");
        let gt = d.join("state_groundtruth_estimate0/data.csv");
        copy(&gt, &t.join("gt.csv"));
        let tr = trajectory::read_euroc(&gt).expect("simulated ground truth");
        trajectory::write_tum(&t.join("traj.tum"), &tr).unwrap();
        trajectory::write_openvins(&t.join("traj_estimate.txt"), &tr).unwrap();
        let files = traj_files(&t);
        all.traj
            .push(fixture("sim", t, files, reader(read_trajectories), true));

        let d = fx.join("mcap-sim");
        simulate(sim::OutputFormat::Mcap, 0.3, Some(small_euroc.clone()), &d);
        let mcap_name = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .find(|n| n.ends_with(".mcap"))
            .expect("simulated mcap");
        let files = vec![
            bin(&mcap_name, Kind::Mcap, 12),
            text("kalibr_imucam_chain.yaml", 1),
            text("state_groundtruth_estimate0/data.csv", 1),
        ];
        // the simulated recording is the only one with usable topics: half of the cases
        // (the real ones are rejected as a whole, and are appended after it below)
        let mut sim_mcap = fixture("sim", d.clone(), files, reader(read_dataset), true);
        sim_mcap.share = 4;
        all.mcap.push(sim_mcap);

        // Basalt JSON of the simulated rig
        let j = fx.join("basalt-sim");
        std::fs::create_dir_all(&j).unwrap();
        calib::write_basalt_json(
            &sim::rigs::euroc_rig(20.0, 200.0, noise),
            &j.join("calib.json"),
        )
        .unwrap();
        all.json.push(fixture(
            "sim",
            j,
            vec![text("calib.json", 1)],
            reader(read_basalt),
            true,
        ));

        // ---- real excerpts
        if let Some(root) = rootvio_tests::shared_data() {
            real(&root, &fx, &mut all);
        }
        all
    })
}

fn real(root: &Path, fx: &Path, all: &mut All) {
    // EuRoC micro excerpt: 3 frames per camera, all IMU rows, the ground truth
    let src = root.join("euroc_V1_01_easy_micro/mav0");
    let d = fx.join("euroc-real");
    for k in 0..2 {
        euroc_cam(
            &src.join(format!("cam{k}")),
            &d.join(format!("mav0/cam{k}")),
            3,
        );
    }
    copy(&src.join("imu0/data.csv"), &d.join("mav0/imu0/data.csv"));
    copy(
        &src.join("imu0/sensor.yaml"),
        &d.join("mav0/imu0/sensor.yaml"),
    );
    copy(
        &src.join("state_groundtruth_estimate0/data.csv"),
        &d.join("mav0/state_groundtruth_estimate0/data.csv"),
    );
    copy(&src.join("body.yaml"), &d.join("mav0/body.yaml"));
    let files = with_pngs(euroc_files(2, true), &d, &["mav0/cam0/data"]);
    all.euroc.push(fixture(
        "real-V1_01_micro",
        d,
        files,
        reader(read_dataset),
        true,
    ));
    let y = fx.join("euroc-yaml-real");
    for k in 0..2 {
        copy(
            &src.join(format!("cam{k}/sensor.yaml")),
            &y.join(format!("cam{k}/sensor.yaml")),
        );
    }
    copy(&src.join("imu0/sensor.yaml"), &y.join("imu0/sensor.yaml"));
    let files = vec![
        text("cam0/sensor.yaml", 2),
        text("cam1/sensor.yaml", 2),
        text("imu0/sensor.yaml", 1),
    ];
    all.yaml.push(fixture(
        "real-euroc-sensor",
        y,
        files,
        reader(read_euroc_yaml),
        true,
    ));

    // KITTI 01 excerpt: 4 frames
    let src = root.join("kitti_01_frames_000000-000050");
    let d = fx.join("kitti-real");
    let s = d.join("sequences/01");
    head(&src.join("sequences/01/times.txt"), &s.join("times.txt"), 4);
    copy(&src.join("sequences/01/calib.txt"), &s.join("calib.txt"));
    for cam in ["image_0", "image_1"] {
        for i in 0..4 {
            let n = format!("{i:06}.png");
            link(
                &src.join("sequences/01").join(cam).join(&n),
                &s.join(cam).join(&n),
            );
        }
    }
    head(&src.join("poses/01.txt"), &d.join("poses/01.txt"), 4);
    let files = with_pngs(
        vec![
            text("sequences/01/times.txt", 4),
            text("sequences/01/calib.txt", 4),
            text("poses/01.txt", 2),
        ],
        &d,
        &["sequences/01/image_1"],
    );
    all.kitti
        .push(fixture("real-01", d, files, reader(read_dataset), true));
    let t = fx.join("traj-real-kitti");
    copy(&src.join("poses/01.txt"), &t.join("poses.txt"));
    copy(&src.join("sequences/01/times.txt"), &t.join("times.txt"));
    let files = traj_files(&t);
    all.traj.push(fixture(
        "real-kitti-01",
        t,
        files,
        reader(read_trajectories),
        true,
    ));

    // measurement streams: 400 rows of each csv
    for name in ["udel_gore_stereo", "tumvi_room1_stereo", "udel_gore_mono"] {
        let src = root.join("streams").join(name);
        let d = fx.join(format!("stream-{name}"));
        let mut files = Vec::new();
        for (rel, n, w) in [
            ("cam0/features.csv", 400, 6),
            ("cam1/features.csv", 400, 4),
            ("imu0/data.csv", 400, 6),
            ("state_groundtruth_estimate0/data.csv", 60, 2),
        ] {
            if src.join(rel).is_file() {
                head(&src.join(rel), &d.join(rel), n);
                files.push(text(rel, w));
            }
        }
        for rel in ["kalibr_imucam_chain.yaml", "kalibr_imu_chain.yaml"] {
            copy(&src.join(rel), &d.join(rel));
            files.push(text(rel, 2));
        }
        all.stream.push(fixture(
            &format!("real-{name}"),
            d.clone(),
            files,
            reader(read_dataset),
            true,
        ));
        // the Kalibr files on their own, and the OpenVINS outputs as trajectories
        let k = fx.join(format!("kalibr-{name}"));
        copy(
            &src.join("kalibr_imucam_chain.yaml"),
            &k.join("kalibr_imucam_chain.yaml"),
        );
        copy(
            &src.join("kalibr_imu_chain.yaml"),
            &k.join("kalibr_imu_chain.yaml"),
        );
        let files = vec![
            text("kalibr_imucam_chain.yaml", 3),
            text("kalibr_imu_chain.yaml", 1),
        ];
        all.yaml.push(fixture(
            &format!("real-{name}"),
            k,
            files,
            reader(read_kalibr),
            true,
        ));
        let t = fx.join(format!("traj-{name}"));
        let ov = src.join("openvins");
        head(
            &ov.join("traj_estimate.txt"),
            &t.join("traj_estimate.txt"),
            200,
        );
        head(
            &ov.join("traj_estimate_cov.txt"),
            &t.join("traj_estimate_cov.txt"),
            200,
        );
        head(
            &src.join("state_groundtruth_estimate0/data.csv"),
            &t.join("gt.csv"),
            200,
        );
        let files = traj_files(&t);
        all.traj.push(fixture(
            &format!("real-{name}"),
            t,
            files,
            reader(read_trajectories),
            true,
        ));
    }
    for dir in ["openvins_euroc_mav", "openvins_tum_vi"] {
        let src = root.join("calib").join(dir);
        let k = fx.join(format!("kalibr-{dir}"));
        copy(
            &src.join("kalibr_imucam_chain.yaml"),
            &k.join("kalibr_imucam_chain.yaml"),
        );
        copy(
            &src.join("kalibr_imu_chain.yaml"),
            &k.join("kalibr_imu_chain.yaml"),
        );
        let files = vec![
            text("kalibr_imucam_chain.yaml", 3),
            text("kalibr_imu_chain.yaml", 1),
        ];
        all.yaml.push(fixture(
            &format!("real-{dir}"),
            k,
            files,
            reader(read_kalibr),
            true,
        ));
    }
    // Basalt calibration JSON
    let mut jsons: Vec<PathBuf> = std::fs::read_dir(root.join("calib/basalt"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with("_calib.json"))
        .collect();
    jsons.push(root.join("streams/udel_gore_stereo/basalt/basalt_calib.json"));
    jsons.sort();
    for p in jsons {
        let stem = p.file_stem().unwrap().to_string_lossy().into_owned();
        let j = fx.join(format!("basalt-{stem}"));
        copy(&p, &j.join("calib.json"));
        all.json.push(fixture(
            &format!("real-{stem}"),
            j,
            vec![text("calib.json", 1)],
            reader(read_basalt),
            true,
        ));
    }
    // TUM trajectories: the first 300 lines of each
    let mut tums: Vec<PathBuf> = std::fs::read_dir(root.join("trajectories"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "tum"))
        .collect();
    tums.sort();
    for p in tums.iter().step_by(3) {
        let stem = p.file_stem().unwrap().to_string_lossy().into_owned();
        let t = fx.join(format!("traj-{stem}"));
        head(p, &t.join("traj.tum"), 300);
        let files = traj_files(&t);
        all.traj.push(fixture(
            &format!("real-{stem}"),
            t,
            files,
            reader(read_trajectories),
            true,
        ));
    }
    // MCAP recordings (none has a usable ROS 2 camera: every one is rejected, cleanly)
    for (dir, file) in [
        ("rosbags-rs_test_bag_mcap", "test_bag_mcap.mcap"),
        ("evo_nav2_turtlebot", "nav2_turtlebot.mcap"),
        ("rosbag2_wrong_rmw_test", "wrong_rmw_test_0.mcap"),
        ("pointcloudset_ouster_ros1", "test.mcap"),
    ] {
        let d = fx.join(format!("mcap-{dir}"));
        copy(&root.join("mcap").join(dir).join(file), &d.join(file));
        all.mcap.push(fixture(
            &format!("real-{dir}"),
            d,
            vec![bin(file, Kind::Mcap, 1)],
            reader(read_dataset),
            false,
        ));
    }
}

// ---------------------------------------------------------------- the runs

fn run(format: &str, pick: impl Fn(&All) -> &Vec<Fixture>) {
    let all = setup();
    let fixtures = pick(all);
    let only = std::env::var(mutate::REPLAY_VAR).ok().and_then(|r| {
        let (f, s) = r.split_once(':')?;
        (f == format).then(|| s.parse::<u64>().ok()).flatten()
    });
    if std::env::var(mutate::REPLAY_VAR).is_ok() && only.is_none() {
        return; // replaying another format
    }
    // peak memory per format: reset the high-water mark (Linux; ignored elsewhere)
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let st = mutate::run_format(
        format,
        fixtures,
        cases(),
        base_seed(),
        TIMEOUT,
        &all.scratch,
        only,
    );
    print_stats(&st, fixtures);
    assert!(
        st.violations.is_empty() && st.baseline_failures.is_empty(),
        "{} violation(s) in {} cases of {format}:\n{}",
        st.violations.len(),
        st.cases,
        mutate::report(&st, 40)
    );
}

fn print_stats(st: &Stats, fixtures: &[Fixture]) {
    let names: Vec<&str> = fixtures.iter().map(|f| f.name.as_str()).collect();
    println!("{}", mutate::table(std::slice::from_ref(st)).trim_end());
    println!("  fixtures: {}", names.join(", "));
    println!("  slowest case: {:.1} ms: {}", st.slowest.0, st.slowest.1);
    if let Ok(status) = std::fs::read_to_string("/proc/self/status") {
        let hwm = status.lines().find(|l| l.starts_with("VmHWM"));
        println!(
            "  peak memory of the test process during the run: {}",
            hwm.map_or("?", |l| l.trim_start_matches("VmHWM:").trim())
        );
    }
    if !st.unlocated.is_empty() {
        println!("  file-level rejections (no line / message index):");
        for (m, n) in &st.unlocated {
            println!("    {n:>6} x {m}");
        }
    }
}

#[test]
fn euroc_readers_survive_mutations() {
    run("euroc", |a| &a.euroc);
}

#[test]
fn kitti_readers_survive_mutations() {
    run("kitti", |a| &a.kitti);
}

#[test]
fn mcap_readers_survive_mutations() {
    run("mcap", |a| &a.mcap);
}

#[test]
fn stream_readers_survive_mutations() {
    run("stream", |a| &a.stream);
}

#[test]
fn calib_yaml_readers_survive_mutations() {
    run("calib-yaml", |a| &a.yaml);
}

#[test]
fn calib_json_readers_survive_mutations() {
    run("calib-json", |a| &a.json);
}

#[test]
fn trajectory_readers_survive_mutations() {
    run("trajectory", |a| &a.traj);
}

#[test]
fn mutators_are_deterministic_and_know_the_structure() {
    // the same seed gives the same mutation
    let text = b"#t,x\n1,2.5\n3,4e-3\n".to_vec();
    let run = |seed| {
        let mut b = text.clone();
        let mut r = mutate::Rng::new(seed);
        let d = mutate::mutate_text(&mut b, &mut r);
        (b, d)
    };
    assert_eq!(run(7), run(7));
    assert_eq!(
        mutate::case_seed(1, "euroc", 3),
        mutate::case_seed(1, "euroc", 3)
    );
    assert_ne!(
        mutate::case_seed(1, "euroc", 3),
        mutate::case_seed(1, "kitti", 3)
    );
    // boundaries: line starts and ends, field separators, both ends
    let bs = mutate::text_boundaries(&text);
    for at in [0, 4, 5, 6, 7, 10, 11, 12, 13, text.len()] {
        assert!(bs.contains(&at), "{at} not in {bs:?}");
    }
    // MCAP records of the simulated recording: the parse reaches the footer and the end magic
    let all = setup();
    let fx = &all.mcap[0];
    let file = fx.files[0].rel.clone();
    let b = std::fs::read(fx.root.join(file)).unwrap();
    let recs = mutate::mcap_records(&b);
    let (s, op, len) = *recs.last().unwrap();
    assert_eq!(op, 0x02, "the last record is the footer");
    assert_eq!(s + 9 + len as usize + 8, b.len(), "then the end magic");
    // a message-level mutation writes a valid MCAP
    let mut r = mutate::Rng::new(3);
    let (m, _) = mutate::mutate_mcap_messages(&b, &mut r).unwrap();
    assert!(mcap::MessageStream::new(&m).is_ok());
    // PNG chunks: IHDR first, IEND last
    let png = fx.root.parent().unwrap().join("euroc-sim/mav0/cam0/data");
    let first = std::fs::read_dir(png)
        .unwrap()
        .flatten()
        .next()
        .unwrap()
        .path();
    let b = std::fs::read(first).unwrap();
    let ch = mutate::png_chunks(&b);
    assert_eq!(&ch[0].2, b"IHDR");
    assert_eq!(&ch.last().unwrap().2, b"IEND");
}
