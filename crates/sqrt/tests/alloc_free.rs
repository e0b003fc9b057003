//! The warm per-frame path of the smoother kernels allocates nothing (ARCHITECTURE "Kernels
//! like faer's"): reset + fill + factor + accumulate + back-substitution for both
//! linearizations (NS and SC), marginalization rows, `Rcs::add_jr` and flat-QR
//! marginalization into a reused prior at a fixed size. A counting global allocator counts the
//! allocations of the test thread while the path runs.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::{Mat, Par};
use nalgebra::{SMatrix, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sqrt::SqrtScalar;
use sqrt::landmark::{LandmarkBlock, POSE_DIM};
use sqrt::linearization::{LandmarkLinearization, SchurBlock};
use sqrt::marg::{
    FlatQrInfo, RankThreshold, SqrtPrior, flat_qr_marginalize_into, flat_qr_marginalize_scratch,
};
use sqrt::rcs::{Rcs, RcsWorkspace, accumulate};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    // `try_with`: the allocator may run while thread-locals are being torn down
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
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

/// Allocations made by the current thread while `f` runs.
fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCS.load(Ordering::Relaxed) - before)
}

const NP: usize = 8;
const N: usize = 6 * NP;

/// Everything a frame needs, allocated up front.
struct Frame<S: SqrtScalar, L> {
    offs: Vec<Vec<usize>>,
    n_obs: Vec<usize>,
    blocks: Vec<L>,
    factor_buf: MemBuffer,
    ws: RcsWorkspace<S>,
    rcs: Rcs<S>,
    dx: Vec<S>,
    imu_j: Mat<S>,
    imu_r: Mat<S>,
    jr_buf: MemBuffer,
    marg_rows: Mat<S>,
    col_map: Vec<usize>,
    stacked_tmpl: Mat<S>,
    stacked: Mat<S>,
    marg_buf: MemBuffer,
    prior: SqrtPrior<S>,
    rng: ChaCha8Rng,
}

impl<S: SqrtScalar, L: LandmarkLinearization<S>> Frame<S, L> {
    fn new(nl: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let offs: Vec<Vec<usize>> = (0..nl)
            .map(|l| {
                let k = 2 + l % 3;
                (0..k).map(|i| 6 * ((l + 2 * i) % NP)).collect()
            })
            .collect();
        let n_obs: Vec<usize> = offs.iter().map(|o| 2 * o.len() + 1).collect();
        let req = StackReq::any_of(
            &n_obs
                .iter()
                .map(|&n| L::factor_scratch(n))
                .collect::<Vec<_>>(),
        );
        let mut blocks = Vec::new();
        blocks.resize_with(nl, L::default);
        let rows: usize = offs.iter().map(|o| 6 * o.len()).sum();
        let (m, n) = (150, 60);
        let stacked_tmpl = Mat::from_fn(m, n + 1, |_, _| S::c(rng.random_range(-1.0..1.0)));
        Self {
            offs,
            n_obs,
            blocks,
            factor_buf: MemBuffer::new(req),
            ws: RcsWorkspace::default(),
            rcs: Rcs::zeros(N),
            dx: (0..N).map(|i| S::c(0.01 * (i % 7) as f64)).collect(),
            imu_j: Mat::from_fn(15, 30, |_, _| S::c(rng.random_range(-1.0..1.0))),
            imu_r: Mat::from_fn(15, 1, |_, _| S::c(rng.random_range(-1.0..1.0))),
            jr_buf: MemBuffer::new(Rcs::<S>::add_jr_scratch(30)),
            marg_rows: Mat::zeros(rows, N + 1),
            col_map: Vec::with_capacity(8),
            stacked: stacked_tmpl.clone(),
            stacked_tmpl,
            marg_buf: MemBuffer::new(flat_qr_marginalize_scratch::<S>(m, n + 1)),
            prior: SqrtPrior {
                j: Mat::zeros(0, 0),
                r: Vec::new(),
            },
            rng,
        }
    }

    /// One frame of the smoother's kernels; returns something that depends on all of it.
    fn frame(&mut self) -> (FlatQrInfo, f64) {
        let r = &mut self.rng;
        let mut g = move || S::c(r.random_range(-1.0..1.0));
        let stack = MemStack::new(&mut self.factor_buf);
        for (l, b) in self.blocks.iter_mut().enumerate() {
            let blk = b.block_mut();
            blk.reset(self.n_obs[l], &self.offs[l]).unwrap();
            for o in 0..self.n_obs[l] {
                let jp = SMatrix::<S, 2, POSE_DIM>::from_fn(|_, _| g());
                blk.add_pose_jacobian(o, o % self.offs[l].len(), &jp);
                blk.set_landmark_jacobian(o, &SMatrix::<S, 2, 3>::from_fn(|_, _| g()));
                blk.set_residual(o, &Vector2::new(g(), g()));
                blk.scale_observation(o, S::c(0.5));
            }
            b.factor(stack).unwrap();
        }
        accumulate(&self.blocks, N, &mut self.ws, &mut self.rcs, Par::Seq).unwrap();
        self.rcs
            .add_jr(
                &[(0, 15), (18, 15)],
                self.imu_j.as_ref(),
                self.imu_r.as_ref(),
                MemStack::new(&mut self.jr_buf),
            )
            .unwrap();
        let mut dec = 0.0;
        for b in &self.blocks {
            dec += b.back_substitute(&self.dx).unwrap().1.f64();
        }
        let mut row0 = 0;
        for b in &self.blocks {
            self.col_map.clear();
            self.col_map
                .extend(b.block().pose_offsets().iter().copied());
            b.write_marg_rows(self.marg_rows.as_mut(), row0, &self.col_map)
                .unwrap();
            row0 += b.n_marg_rows();
        }
        self.stacked.copy_from(&self.stacked_tmpl);
        let info = flat_qr_marginalize_into(
            self.stacked.as_mut(),
            15,
            RankThreshold::default_for::<S>(),
            Par::Seq,
            MemStack::new(&mut self.marg_buf),
            &mut self.prior,
        );
        (info, dec + self.rcs.h[(0, 0)].f64() + self.prior.r[0].f64())
    }
}

fn check<S: SqrtScalar, L: LandmarkLinearization<S>>(name: &str) {
    let mut f = Frame::<S, L>::new(40);
    // warm-up: buffers grow to their working size
    f.frame();
    f.frame();
    for _ in 0..3 {
        let ((info, v), n) = count(|| f.frame());
        assert!(v.is_finite() && info.rank == 60);
        assert_eq!(n, 0, "{name}: {n} allocation(s) on the warm per-frame path");
    }
}

#[test]
fn warm_per_frame_path_allocates_nothing() {
    // the counter works
    let (_, n) = count(|| std::hint::black_box(vec![1u8; 10]));
    assert!(n >= 1);
    check::<f64, LandmarkBlock<f64>>("NS f64");
    check::<f32, LandmarkBlock<f32>>("NS f32");
    check::<f64, SchurBlock<f64>>("SC f64");
    check::<f32, SchurBlock<f32>>("SC f32");
}
