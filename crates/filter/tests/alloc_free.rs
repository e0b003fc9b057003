//! The square-root filter's frame allocates nothing once the window is full: a counting global
//! allocator over `add_imu` and `add_frame` of simulated stereo streams (seed 000 Table II
//! settings, three seeds), after the first 5 s (the window is full and SLAM features are on by
//! then; the track bookkeeping is reserved at construction, so no buffer reaches a new
//! high-water mark later, which on another machine's rounding could fall on any frame). The
//! one allocation `add_frame` keeps is the boxed pose covariance of the estimate it returns.
//! Run MSCKF-only and with SLAM features (their initialization into `U` on most frames, and
//! the MSCKF rows' compression on some). (A test binary of its own: the counting allocator is
//! global.)

use backend::{Backend, GroundTruth};
use filter::{Filter, FilterConfig, UpdateKind};
use measurement::{FeatureFrame, Measurement};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;
thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    // per thread: the two tests run in parallel
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
fn note() {
    if ON.try_with(|c| c.get()).unwrap_or(false) {
        let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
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

fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCS.with(|a| a.get());
    ON.with(|c| c.set(true));
    let r = f();
    ON.with(|c| c.set(false));
    (r, ALLOCS.with(|a| a.get()) - before)
}

/// Per frame after `warm_s`: (allocations, IMU samples since the previous frame included; SLAM
/// initializations so far; t), and the MSCKF rows compressed over those frames.
fn per_frame(
    kind: UpdateKind,
    max_slam: usize,
    seed: u64,
    warm_s: f64,
) -> (Vec<(usize, usize, i64)>, u64) {
    let dir = tempfile::tempdir().unwrap();
    let mut sc = sim::SimConfig::new(sim::OutputFormat::Stream);
    sc.duration_s = Some(25.0);
    sc.seed = seed;
    sim::simulate(&sc, dir.path(), &|_, _| {}).unwrap();
    let ds = datasets::Dataset::open(dir.path()).unwrap();
    let rig = ds.info().rig.clone().unwrap();
    let rows = trajectory::read_euroc_states(ds.info().ground_truth.as_ref().unwrap()).unwrap();
    let cfg = FilterConfig {
        update: kind,
        max_slam,
        // the health record's eigenvalue check every 100 frames allocates (an SVD)
        health_eig_every: 0,
        ..FilterConfig::default()
    };
    let mut f = Filter::<f32>::new(cfg, &rig, Some(GroundTruth::new(rows))).unwrap();
    let mut pending: Option<FeatureFrame> = None;
    let mut t0 = None;
    let mut out = Vec::new();
    let mut imu_allocs = 0;
    let compressed = |f: &Filter<f32>| {
        f.diagnostics()
            .counters
            .get("msckf_rows_compressed")
            .copied()
            .unwrap_or(0)
    };
    let mut compressed_at_warm = None;
    for m in ds.measurements().unwrap() {
        let m = m.unwrap();
        let t = m.t_ns();
        let t0 = *t0.get_or_insert(t);
        let warm = (t - t0) as f64 * 1e-9 > warm_s;
        if warm && compressed_at_warm.is_none() {
            compressed_at_warm = Some(compressed(&f));
        }
        let mut frame = |f: &mut Filter<f32>, fr: &FeatureFrame, imu_allocs: &mut usize| {
            let (e, n) = count(|| f.add_frame(fr).unwrap());
            drop(e);
            if warm {
                let inits = f.diagnostics().counters.get("slam_initialized").copied();
                out.push((n + *imu_allocs, inits.unwrap_or(0) as usize, fr.t_ns));
            }
            *imu_allocs = 0;
        };
        match m {
            Measurement::Imu(s) => {
                let ((), n) = count(|| f.add_imu(&s).unwrap());
                imu_allocs += n;
                if let Some(fr) = pending.take_if(|fr| s.t_ns >= fr.t_ns + 5_000_000) {
                    frame(&mut f, &fr, &mut imu_allocs);
                }
            }
            Measurement::Features(fr) => {
                if let Some(p) = pending.take() {
                    frame(&mut f, &p, &mut imu_allocs);
                }
                pending = Some(fr);
            }
            Measurement::Images(_) => {}
        }
    }
    let during = compressed(&f) - compressed_at_warm.unwrap_or(0);
    (out, during)
}

fn check(kind: UpdateKind) {
    // MSCKF only, then with SLAM features (re-observations, delayed initialization into U and
    // marginalization on most frames): every frame after the warm-up allocates exactly the
    // estimate's box
    for (seed, max_slam) in [(3, 0), (3, 50), (8, 0), (8, 50), (10, 0), (10, 50)] {
        let (v, compressed) = per_frame(kind, max_slam, seed, 5.0);
        assert!(v.len() > 150, "{}", v.len());
        // with SLAM columns the MSCKF rows are compressed on some measured frames
        assert!(
            max_slam == 0 || compressed > 0,
            "{kind:?}: no MSCKF rows compressed while measured"
        );
        let bad: Vec<_> = v.iter().filter(|x| x.0 != 1).take(10).collect();
        assert!(
            bad.is_empty(),
            "{kind:?}, seed {seed}, max_slam {max_slam}: frames allocating ≠ 1 (allocs, SLAM inits so far, t): {bad:?}"
        );
        let inits = v.last().unwrap().1 - v[0].1;
        assert!(
            (max_slam == 0) == (inits == 0) && (max_slam == 0 || inits > 100),
            "{kind:?}, max_slam {max_slam}: {inits} SLAM initializations while measured"
        );
    }
}

#[test]
fn srf_pqr_frame_allocates_only_its_estimate() {
    check(UpdateKind::Pqr);
}

#[test]
fn srf_llt_frame_allocates_only_its_estimate() {
    check(UpdateKind::Llt);
}
