//! Identity tests of the smoother's linearization and marginalization on a synthetic window
//! (Basalt's `test_linearization` setup: 6 frames, 2 cameras, 60 landmarks, a prior on the
//! first two frames with a non-zero offset from their linearization points).

use super::*;
use crate::window::Frame;
use camera::{Camera, CameraModelKind};
use geometry::SO3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sqrt::landmark::LandmarkBlock;
use sqrt::linearization::SchurBlock;

fn rig() -> CamRig<f64> {
    let cam = Camera::<f64>::from_params(
        CameraModelKind::KannalaBrandt4,
        &[380.0, 380.0, 320.0, 240.0, 0.01, -0.005, 0.002, -0.001],
    )
    .unwrap();
    let t0 = SE3::new(
        SO3::exp(&Vector3::new(0.01, -0.02, 0.005)),
        Vector3::new(0.01, 0.0, 0.0),
    );
    let t1 = SE3::new(
        SO3::exp(&Vector3::new(-0.01, 0.015, 0.0)),
        Vector3::new(0.11, 0.002, 0.0),
    );
    CamRig {
        cams: vec![cam.clone(), cam],
        t_i_c: vec![t0, t1],
    }
}

/// A VO window (pose-only dims) in f64 with a square-root or Hessian prior on frames 0 and 1.
fn window<B: LandmarkLinearization<f64>>(marg: MargKind, vio: bool) -> Engine<f64, B> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cfg = SmootherConfig {
        marg,
        obs_std_dev: 2.0,
        obs_huber_thresh: 0.5,
        ..Default::default()
    };
    let noise = vio.then_some(ImuNoise::SIM_DEFAULT);
    let mut e = Engine::<f64, B>::new(cfg, rig(), noise, !vio, 0, None.into());
    let dt = 50_000_000i64;
    let mut truth = Vec::new();
    for i in 0..6 {
        let t = 1_000_000_000 + i as i64 * dt;
        let r = SO3::exp(&Vector3::new(
            rng.random_range(-0.02..0.02),
            rng.random_range(-0.02..0.02),
            rng.random_range(-0.02..0.02),
        ));
        let s = NavState {
            t_ns: t,
            t_w_i: SE3::new(r, Vector3::new(0.1 * i as f64, 0.0, 0.0)),
            vel_w: Vector3::new(2.0, 0.0, 0.0),
            bias_gyro: Vector3::zeros(),
            bias_accel: Vector3::zeros(),
        };
        truth.push(s);
        let mut f = Frame::new(s, true);
        f.is_kf = true;
        e.frames.insert(t, f);
    }
    if vio {
        // IMU consistent with the constant-velocity motion (ideal samples, gravity only)
        let g = imu::gravity_w::<f64>();
        let mut samples = Vec::new();
        let mut t = truth[0].t_ns - 5_000_000;
        while t <= truth[5].t_ns + 5_000_000 {
            samples.push(ImuSample {
                t_ns: t,
                gyro: Vector3::zeros(),
                accel: truth[0].t_w_i.r.inverse().act(&(-g)),
            });
            t += 5_000_000;
        }
        for w in truth.windows(2) {
            let pre = Preintegration::integrate(
                &samples,
                w[0].t_ns,
                w[1].t_ns,
                Vector3::zeros(),
                Vector3::zeros(),
                &ImuNoise::SIM_DEFAULT,
            )
            .unwrap();
            let l = pre.sqrt_info().unwrap();
            e.preint.insert(w[0].t_ns, (pre, l));
        }
    }
    // 10 landmarks per frame, hosted in cam0, observed by every frame and camera
    let mut id = 0u64;
    for (h, sh) in truth.iter().enumerate() {
        for _ in 0..10 {
            let p_w = sh.t_w_i.act(&Vector3::new(
                rng.random_range(-1.0..1.0) + 5.0,
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ));
            let t_w_c0 = sh.t_w_i * e.rig.t_i_c[0];
            let mut lm = InvDistLandmark::from_point(&t_w_c0.inverse().act(&p_w));
            lm.inv_dist *= 1.05; // not at the optimum
            let mut obs = Vec::new();
            for st in &truth {
                for c in 0..2 {
                    let t_w_c = st.t_w_i * e.rig.t_i_c[c];
                    let p_c = t_w_c.inverse().act(&p_w);
                    if let Some(uv) = e.rig.cams[c].project(&p_c) {
                        let n = Vector2::new(
                            rng.random_range(-0.01..0.01),
                            rng.random_range(-0.01..0.01),
                        );
                        obs.push(Obs {
                            t_ns: st.t_ns,
                            cam: c,
                            uv: uv + n,
                        });
                    }
                }
            }
            e.landmarks.insert(id, Landmark::new((sh.t_ns, 0), lm, obs));
            id += 1;
        }
        let _ = h;
    }
    // perturb the estimate, then freeze frames 0 and 1 with a prior; offset them from lin
    let dim = e.full_dim;
    let keys: Vec<i64> = e.frames.keys().copied().collect();
    for (k, t) in keys.iter().enumerate() {
        let f = e.frames.get_mut(t).unwrap();
        if k < 2 {
            f.set_linearized();
        }
        let d: Vec<f64> = (0..dim).map(|_| rng.random_range(-0.01..0.01)).collect();
        f.apply(&d);
    }
    let np = 2 * dim;
    let mut j = Mat::<f64>::zeros(np, np);
    let mut r = vec![0.0; np];
    for i in 0..np {
        j[(i, i)] = 1e3;
        r[i] = 10.0 * rng.random_range(-1.0..1.0);
    }
    let form = match marg {
        MargKind::Sc => PriorForm::Hessian {
            h: j.transpose() * &j,
            b: Mat::from_fn(np, 1, |i, _| 1e3 * r[i]),
        },
        _ => PriorForm::Sqrt { j, r },
    };
    e.prior = Some(Prior {
        form,
        frames: vec![(keys[0], dim), (keys[1], dim)],
    });
    e.current_ids = e.landmarks.keys().copied().collect();
    e
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / (1.0 + a.abs().max(b.abs()))
}

fn total<B: LandmarkLinearization<f64>>(
    e: &Engine<f64, B>,
    lin: &Linearization<f64>,
    dx: &[f64],
) -> (f64, Vec<Vector3<f64>>) {
    let mut l = e.pose_model_decrease(lin, dx);
    let mut dls = Vec::new();
    for (i, b) in e.blocks[..e.block_ids.len()].iter().enumerate() {
        if e.block_ok[i] {
            let (dl, dec) = b.back_substitute(dx).unwrap();
            l += dec;
            dls.push(dl);
        }
    }
    (l, dls)
}

fn check_ns_sc(vio: bool) {
    let mut ns = window::<LandmarkBlock<f64>>(MargKind::Sqrt, vio);
    let mut sc = window::<SchurBlock<f64>>(MargKind::Sqrt, vio);
    let (mut lin_ns, mut lin_sc) = (Linearization::default(), Linearization::default());
    ns.linearize(&mut lin_ns).unwrap();
    sc.linearize(&mut lin_sc).unwrap();
    ns.build_rcs(&mut lin_ns).unwrap();
    sc.build_rcs(&mut lin_sc).unwrap();
    let n = lin_ns.order.n;
    assert_eq!(n, lin_sc.order.n);
    assert!(
        rel(lin_ns.cost, lin_sc.cost) < 1e-12,
        "{} {}",
        lin_ns.cost,
        lin_sc.cost
    );
    let (mut dh, mut hmax, mut db, mut bmax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for c in 0..n {
        for r in c..n {
            dh = dh.max((ns.rcs.h[(r, c)] - sc.rcs.h[(r, c)]).abs());
            hmax = hmax.max(ns.rcs.h[(r, c)].abs());
        }
        db = db.max((ns.rcs.b[(c, 0)] - sc.rcs.b[(c, 0)]).abs());
        bmax = bmax.max(ns.rcs.b[(c, 0)].abs());
    }
    assert!(dh / hmax < 1e-8, "H differs: {dh:e} of {hmax:e}");
    assert!(db / bmax < 1e-8, "b differs: {db:e} of {bmax:e}");
    // the same increment gives the same model cost decrease and landmark updates
    let mut dx = vec![0.0; n];
    solve_damped(&ns.rcs, 1e-4, 1e-6, &mut ns.solve_ws, &mut dx).unwrap();
    let (l_ns, dl_ns) = total(&ns, &lin_ns, &dx);
    let (l_sc, dl_sc) = total(&sc, &lin_sc, &dx);
    assert!(l_ns > 0.0);
    // the optimizer's shortcut: the blocks' decrease at δx = 0 plus the RCS quadratic model
    for (e, lin, l) in [(&ns.rcs, &lin_ns, l_ns), (&sc.rcs, &lin_sc, l_sc)] {
        let fast = lin.eliminated_decrease + e.model_decrease(&dx);
        assert!(
            rel(fast, l) < 1e-8,
            "model decrease from the RCS {fast} vs by rows {l}"
        );
    }
    fn increments_match<B: LandmarkLinearization<f64>>(
        e: &Engine<f64, B>,
        dls: &[Vector3<f64>],
        dx: &[f64],
    ) {
        for (blk, want) in e.blocks[..e.block_ids.len()].iter().zip(dls) {
            let d = blk.landmark_increment(dx).unwrap();
            assert!((d - want).norm() < 1e-12 * (1.0 + d.norm()));
        }
    }
    increments_match(&ns, &dl_ns, &dx);
    increments_match(&sc, &dl_sc, &dx);
    assert!(rel(l_ns, l_sc) < 1e-8, "model cost change {l_ns} vs {l_sc}");
    for (a, b) in dl_ns.iter().zip(&dl_sc) {
        assert!((a - b).norm() < 1e-8 * (1.0 + a.norm()), "{a} vs {b}");
    }
}

#[test]
fn ns_and_sc_linearizations_agree_vo() {
    check_ns_sc(false);
}

#[test]
fn ns_and_sc_linearizations_agree_vio() {
    check_ns_sc(true);
}

/// Marginalizes the oldest frames of the same window with flat QR and with the Schur
/// complement; the priors agree as Hessians (`JᵀJ = H`, `Jᵀr = b`).
#[test]
fn flat_qr_and_schur_marginalization_agree() {
    for vio in [false, true] {
        let mut q = window::<LandmarkBlock<f64>>(MargKind::Sqrt, vio);
        let mut s = window::<LandmarkBlock<f64>>(MargKind::Sc, vio);
        // the Hessian window's prior equals the square-root one: H = JᵀJ, b = Jᵀr
        for e in [&mut q.cfg, &mut s.cfg] {
            e.max_states = 4;
            e.max_kfs = 4;
        }
        // odd landmarks are lost: marginalized with their observations
        for e in [&mut q.current_ids, &mut s.current_ids] {
            // (stays sorted)
            e.retain(|id| id % 2 == 0);
        }
        q.marginalize().unwrap();
        s.marginalize().unwrap();
        let (j, r) = q.sqrt_prior().unwrap();
        let PriorForm::Hessian { h, b } = &s.prior.as_ref().unwrap().form else {
            panic!("SC gives a Hessian prior")
        };
        let hq = j.transpose() * j;
        let n = h.nrows();
        assert_eq!(hq.nrows(), n);
        let rm = faer::MatRef::from_column_major_slice(r, r.len(), 1);
        let bq = j.transpose() * rm;
        let (mut dh, mut hm) = (0.0f64, 0.0f64);
        for c in 0..n {
            for i in 0..n {
                dh = dh.max((hq[(i, c)] - h[(i, c)]).abs());
                hm = hm.max(h[(i, c)].abs());
            }
        }
        let mut dbm = 0.0f64;
        let mut bm = 0.0f64;
        for i in 0..n {
            dbm = dbm.max((bq[(i, 0)] - b[(i, 0)]).abs());
            bm = bm.max(b[(i, 0)].abs());
        }
        assert!(dh / hm < 1e-8, "vio={vio}: H differs {dh:e} of {hm:e}");
        assert!(
            dbm / bm.max(1e-12) < 1e-6,
            "vio={vio}: b differs {dbm:e} of {bm:e}"
        );
        assert_eq!(q.frames.len(), s.frames.len());
    }
}

/// Counts the allocations of the current thread while a closure runs.
mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;
    use std::sync::atomic::{AtomicUsize, Ordering};

    struct Counting;
    static ALLOCS: AtomicUsize = AtomicUsize::new(0);
    thread_local! {
        static ON: Cell<bool> = const { Cell::new(false) };
    }
    fn note() {
        // `try_with`: the allocator may run while thread-locals are torn down
        if ON.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
    }
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            note();
            unsafe { System.alloc(l) }
        }
        unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
            note();
            unsafe { System.alloc_zeroed(l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            note();
            unsafe { System.realloc(p, l, n) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            unsafe { System.dealloc(p, l) }
        }
    }
    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Allocations made by this thread while `f` runs.
    pub fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
        let before = ALLOCS.load(Ordering::Relaxed);
        ON.with(|c| c.set(true));
        let r = f();
        ON.with(|c| c.set(false));
        (r, ALLOCS.load(Ordering::Relaxed) - before)
    }
}

/// Allocations per frame of the estimator's numerical path (LM with linearization, RCS,
/// solve, back-substitution and cost; outlier removal; marginalization) over the frames of a
/// simulated stereo VIO stream (seed `seed`) once the window is full, and of the window
/// bookkeeping (IMU prediction, observations, keyframe and triangulation).
fn steady_state_allocations<S: SqrtScalar>(marg: MargKind, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stream");
    let mut sc = sim::SimConfig::new(sim::OutputFormat::Stream);
    sc.duration_s = Some(16.0);
    sc.seed = seed;
    sim::simulate(&sc, &path, &|_, _| {}).unwrap();
    let ds = datasets::Dataset::open(&path).unwrap();
    let rig = ds.info().rig.clone().unwrap();
    let rows = trajectory::read_euroc_states(ds.info().ground_truth.as_ref().unwrap()).unwrap();
    let cams = CamRig {
        cams: rig.cameras.iter().map(|c| c.camera.cast()).collect(),
        t_i_c: rig.cameras.iter().map(|c| c.t_i_c.cast::<S>()).collect(),
    };
    let cfg = SmootherConfig {
        marg,
        ..Default::default()
    };
    let noise = rig.imu.as_ref().map(|i| i.noise);
    let mut e = Engine::<S, LandmarkBlock<S>>::new(
        cfg,
        cams,
        noise,
        false,
        rig.time_offset_ns,
        Some(backend::GroundTruth::new(rows)).into(),
    );
    let (mut numeric, mut bookkeeping) = (Vec::new(), Vec::new());
    let mut nframe = 0;
    for m in ds.measurements().unwrap() {
        match m.unwrap() {
            measurement::Measurement::Imu(s) => e.add_imu(&s).unwrap(),
            measurement::Measurement::Features(f) => {
                nframe += 1;
                if nframe <= 120 {
                    e.add_frame(&f).unwrap();
                    continue;
                }
                // `add_frame`, stage by stage
                let t = f.t_ns + e.time_offset_ns;
                let (_, a_book) = counting::count(|| {
                    let s = e.predict(t).unwrap();
                    e.frames.insert(t, Frame::new(s, true));
                    e.add_observations(t, &f);
                    e.keyframe_and_triangulate(t);
                });
                let (_, a_num) = counting::count(|| {
                    e.optimize().unwrap();
                    e.remove_outliers();
                    e.marginalize().unwrap();
                });
                numeric.push(a_num);
                bookkeeping.push(a_book);
            }
            _ => {}
        }
    }
    (numeric, bookkeeping)
}

/// Three seeds: the buffers are reserved for the window's bounds or grow with headroom, so no
/// steady-state frame reaches a new high-water mark (before, 3 of 8 seeds did on some frame,
/// and which frame depends on the machine's rounding).
#[test]
fn numerical_path_allocates_nothing_once_warm() {
    let runs = [5, 8, 16].into_iter().flat_map(|seed| {
        [
            (
                format!("f32, seed {seed}"),
                steady_state_allocations::<f32>(MargKind::Sqrt, seed),
            ),
            (
                format!("f64, seed {seed}"),
                steady_state_allocations::<f64>(MargKind::Sqrt, seed),
            ),
        ]
    });
    for (name, (num, book)) in runs {
        assert!(num.len() > 30, "{name}: {} steady frames", num.len());
        let total: usize = num.iter().sum();
        let frames_alloc = num.iter().filter(|&&a| a > 0).count();
        eprintln!(
            "{name}: numerical path {total} allocations in {} frames ({frames_alloc} frames \
             allocating); bookkeeping {:.1} allocations per frame",
            num.len(),
            book.iter().sum::<usize>() as f64 / book.len() as f64
        );
        assert_eq!(total, 0, "{name}: per-frame allocations {num:?}");
        // the window maps and the observation pool only grow to new high-water marks
        let book_total: usize = book.iter().sum();
        assert!(
            2 * book_total < book.len(),
            "{name}: bookkeeping allocations {book:?}"
        );
    }
}
