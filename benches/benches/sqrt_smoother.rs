//! Smoother-side square-root kernels (seed 001): landmark nullspace QR, RCS accumulation,
//! RCS LDLT solve (nalgebra vs faer), flat-QR vs Schur-complement marginalization; f32 vs f64,
//! with GFLOP/s next to the single-core peak measured in the same run. Plain medians.
//!
//! FLOP formulas (useful work only, no padding):
//! - landmark QR, m = 2·n_obs rows, w = 6k + 4 used columns: Σ_{j<3} 4(m−j)·w
//! - landmark Schur factor (SC), p = 6k: m·p(p+1) + 2mp (JpᵀJp, Jpᵀr) + 8mp (H_lp, b_l) + 3p²
//!   (the local Schur update); counted as useful work of the same job as the QR row
//! - RCS accumulation, per block m = 2·n_obs − 3 useful nullspace rows, p = 6k: m·p(p+1) + 2mp
//!   (the block's 2·n_obs rows include the 3 landmark damping rows, zero while undamped)
//! - LDLT / Cholesky solve of n columns: n³/3 + 2n²
//! - flat QR of m × (n+1): Σ_{j<n} 4(m−j)(n+1−j) (Householder: 2mn² − 2n³/3 for square-ish)
//! - SC marginalization: H = JᵀJ (m·n(n+1) + 2mn) + Schur (2·n_μ·n_κ² + 2n_μ²n_κ) + LDLT n_κ³/3

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{Mat, Par};
use nalgebra::{SMatrix, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rootvio_benches::{Row, print_table, single_core_peak_gflops, time_median};
use sqrt::SqrtScalar;
use sqrt::landmark::{LandmarkBlock, POSE_DIM};
use sqrt::linearization::{LandmarkLinearization, SchurBlock};
use sqrt::marg::{RankThreshold, SqrtPrior, flat_qr_marginalize_into, flat_qr_marginalize_scratch};
use sqrt::rcs::{
    LocalSystem, Rcs, RcsBlock, RcsWorkspace, SolveWorkspace, SolverKind, accumulate,
    solve_damped_with,
};
use sqrt::schur::{ldlt_sqrt, schur_marginalize, schur_marginalize_scratch};
use std::hint::black_box;
use std::time::Instant;

/// Median seconds per call, with the repetition count chosen for ~`budget` seconds.
fn measure<F: FnMut()>(mut f: F, budget: f64) -> f64 {
    let t0 = Instant::now();
    f();
    let est = t0.elapsed().as_secs_f64().max(1e-7);
    let reps = ((budget / est) as usize).clamp(5, 3000);
    time_median(f, reps)
}

/// Median seconds of `op` on a fresh `copy` of `tmpl` into `work` (budget `budget` seconds),
/// minus the median time of the copy alone.
fn measure_minus_copy<T>(
    tmpl: &T,
    work: &mut T,
    copy: impl Fn(&mut T, &T),
    mut op: impl FnMut(&mut T),
    budget: f64,
) -> f64 {
    let t_all = measure(
        || {
            copy(work, tmpl);
            op(work);
        },
        budget,
    );
    let t_copy = measure(
        || {
            copy(work, tmpl);
            black_box(&*work);
        },
        0.05,
    );
    (t_all - t_copy).max(1e-9)
}

fn rnd(r: &mut ChaCha8Rng) -> f64 {
    r.random_range(-1.0..1.0)
}

fn block<S: SqrtScalar>(
    r: &mut ChaCha8Rng,
    n_obs: usize,
    k: usize,
    base: usize,
) -> LandmarkBlock<S> {
    let offs: Vec<usize> = (0..k).map(|i| 6 * (base + i)).collect();
    let mut b = LandmarkBlock::<S>::new(n_obs, &offs).unwrap();
    for o in 0..n_obs {
        let j = SMatrix::<S, 2, POSE_DIM>::from_fn(|_, _| S::c(rnd(r)));
        b.add_pose_jacobian(o, o % k, &j);
        b.add_pose_jacobian(o, 0, &j);
        b.set_landmark_jacobian(o, &SMatrix::<S, 2, 3>::from_fn(|_, _| S::c(rnd(r))));
        b.set_residual(o, &Vector2::new(S::c(rnd(r)), S::c(rnd(r))));
    }
    b
}

fn qr_flops(n_obs: usize, k: usize) -> f64 {
    let m = 2 * n_obs;
    let w = 6 * k + 4;
    (0..3).map(|j| 4.0 * (m - j) as f64 * w as f64).sum()
}

/// Landmark QR time (copy of the linearized block subtracted).
fn landmark_qr<S: SqrtScalar>(n_obs: usize, k: usize) -> f64 {
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let tmpl = block::<S>(&mut r, n_obs, k, 0);
    let mut b = tmpl.clone();
    let mut buf = MemBuffer::new(LandmarkBlock::<S>::qr_scratch(n_obs));
    measure_minus_copy(
        &tmpl,
        &mut b,
        |b, t| b.clone_from(t),
        |b| {
            b.qr_in_place(MemStack::new(&mut buf)).unwrap();
            black_box(&*b);
        },
        0.25,
    )
}

/// Landmark Schur factorization (`--opt sc`) of the same block.
fn landmark_sc<S: SqrtScalar>(n_obs: usize, k: usize) -> f64 {
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let tmpl = block::<S>(&mut r, n_obs, k, 0);
    let mut sc = SchurBlock::<S>::default();
    sc.block_mut().clone_from(&tmpl);
    measure(
        || {
            sc.factor_damped(S::c(0.0)).unwrap();
            black_box(&sc);
        },
        0.25,
    )
}

/// Nullspace rows of a landmark block that carry information: 2·n_obs − 3 (the block's
/// 2·n_obs rows include the 3 landmark damping rows, which hold nothing while undamped).
fn useful_rows(n_obs: usize) -> f64 {
    (2 * n_obs - 3) as f64
}

fn sc_flops(n_obs: usize, k: usize) -> f64 {
    let (m, p) = ((2 * n_obs) as f64, (6 * k) as f64);
    m * p * (p + 1.0) + 2.0 * m * p + 8.0 * m * p + 3.0 * p * p
}

/// A window of `np` poses with `nl` landmarks of 2–30 observations (seen by up to 8 poses).
fn window<S: SqrtScalar, L: LandmarkLinearization<S>>(np: usize, nl: usize) -> (Vec<L>, f64) {
    let mut r = ChaCha8Rng::seed_from_u64(2);
    let mut flops = 0.0;
    let blocks = (0..nl)
        .map(|l| {
            let n_obs = 2 + (l * 7) % 29;
            let k = n_obs.min(8).min(np);
            let base = (l * 3) % (np - k + 1);
            let mut b = L::default();
            b.block_mut()
                .clone_from(&block::<S>(&mut r, n_obs, k, base));
            let mut buf = MemBuffer::new(L::factor_scratch(n_obs));
            b.factor(MemStack::new(&mut buf)).unwrap();
            let (m, p) = (useful_rows(n_obs), (6 * k) as f64);
            flops += m * p * (p + 1.0) + 2.0 * m * p;
            b
        })
        .collect();
    (blocks, flops)
}

fn rcs_accumulate<S: SqrtScalar, L: LandmarkLinearization<S>>(
    np: usize,
    nl: usize,
    threads: usize,
) -> (f64, f64) {
    let (blocks, flops) = window::<S, L>(np, nl);
    let n = 6 * np;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut ws = RcsWorkspace::default();
    let mut sys = Rcs::zeros(n);
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let t = pool.install(|| {
        measure(
            || accumulate(&blocks, n, &mut ws, &mut sys, par).unwrap(),
            0.3,
        )
    });
    (t, flops)
}

/// One block's local nullspace Gram (the kernel inside the accumulation, without scatter).
fn local_gram<S: SqrtScalar>(n_obs: usize, k: usize) -> f64 {
    let mut r = ChaCha8Rng::seed_from_u64(5);
    let mut b = block::<S>(&mut r, n_obs, k, 0);
    let mut buf = MemBuffer::new(LandmarkBlock::<S>::qr_scratch(n_obs));
    b.qr_in_place(MemStack::new(&mut buf)).unwrap();
    let mut ls = LocalSystem::default();
    measure(|| b.local_system(&mut ls).unwrap(), 0.1)
}

fn spd<S: SqrtScalar>(n: usize) -> Rcs<S> {
    let mut r = ChaCha8Rng::seed_from_u64(3);
    let a = Mat::<f64>::from_fn(2 * n, n, |_, _| rnd(&mut r));
    let h = a.transpose() * &a;
    Rcs {
        h: Mat::from_fn(n, n, |i, j| S::c(h[(i, j)])),
        b: Mat::from_fn(n, 1, |_, _| S::c(rnd(&mut r))),
    }
}

fn solve<S: SqrtScalar>(n: usize, kind: SolverKind) -> f64 {
    let sys = spd::<S>(n);
    let mut ws = SolveWorkspace::default();
    let mut dx = vec![S::c(0.0); n];
    measure(
        || solve_damped_with(&sys, S::c(1e-4), S::c(1e-6), kind, &mut ws, &mut dx).unwrap(),
        0.15,
    )
}

fn stacked<S: SqrtScalar>(m: usize, n: usize) -> Mat<S> {
    let mut r = ChaCha8Rng::seed_from_u64(4);
    Mat::from_fn(m, n + 1, |_, _| S::c(rnd(&mut r)))
}

fn flat_qr_flops(m: usize, n: usize) -> f64 {
    (0..n)
        .map(|j| 4.0 * (m - j) as f64 * (n + 1 - j) as f64)
        .sum()
}

fn sc_marg_flops(m: usize, n: usize, nm: usize) -> f64 {
    let (m, n, nm, nk) = (m as f64, n as f64, nm as f64, (n - nm) as f64);
    m * n * (n + 1.0) + 2.0 * m * n + 2.0 * nm * nk * nk + 2.0 * nm * nm * nk + nk * nk * nk / 3.0
}

fn flat_qr_marg<S: SqrtScalar>(m: usize, n: usize, nm: usize) -> f64 {
    let tmpl = stacked::<S>(m, n);
    let mut a = tmpl.clone();
    let mut buf = MemBuffer::new(flat_qr_marginalize_scratch::<S>(m, n + 1));
    let tol = RankThreshold::default_for::<S>();
    let mut prior = SqrtPrior {
        j: Mat::zeros(0, 0),
        r: Vec::new(),
    };
    measure_minus_copy(
        &tmpl,
        &mut a,
        |a, t| a.copy_from(t),
        |a| {
            black_box(flat_qr_marginalize_into(
                a.as_mut(),
                nm,
                tol,
                Par::Seq,
                MemStack::new(&mut buf),
                &mut prior,
            ));
        },
        0.3,
    )
}

/// faer's (blocked, non-flat) Householder QR of the same stacked matrix, for reference.
fn faer_qr<S: SqrtScalar>(m: usize, n: usize) -> f64 {
    let tmpl = stacked::<S>(m, n);
    let mut a = tmpl.clone();
    let bs = faer::linalg::qr::no_pivoting::factor::recommended_block_size::<S>(m, n + 1);
    let mut q = Mat::<S>::zeros(bs, n + 1);
    let mut buf = MemBuffer::new(
        faer::linalg::qr::no_pivoting::factor::qr_in_place_scratch::<S>(
            m,
            n + 1,
            bs,
            Par::Seq,
            Default::default(),
        ),
    );
    measure_minus_copy(
        &tmpl,
        &mut a,
        |a, t| a.copy_from(t),
        |a| {
            black_box(faer::linalg::qr::no_pivoting::factor::qr_in_place(
                a.as_mut(),
                q.as_mut(),
                Par::Seq,
                MemStack::new(&mut buf),
                Default::default(),
            ));
        },
        0.2,
    )
}

/// SC marginalization on the same stacked rows: H = JᵀJ, pseudo-Schur, then (optionally) the
/// LDLT square root back to J form (seed 001 Table 4 "SC+SC" stores the prior as a square root).
fn sc_marg<S: SqrtScalar>(m: usize, n: usize, nm: usize, with_sqrt: bool) -> f64 {
    let a = stacked::<S>(m, n);
    let nk = n - nm;
    let mut hb = Mat::<S>::zeros(n, n + 1);
    let mut out = Mat::<S>::zeros(nk, nk + 1);
    let mut buf = MemBuffer::new(schur_marginalize_scratch::<S>(n, nm));
    measure(
        || {
            {
                let (h, b) = hb.as_mut().split_at_col_mut(n);
                sqrt::schur::hessian_from_stacked(a.as_ref(), h, b, Par::Seq);
            }
            schur_marginalize(
                hb.as_ref(),
                nm,
                1e-7,
                out.as_mut(),
                Par::Seq,
                MemStack::new(&mut buf),
            );
            if with_sqrt {
                black_box(ldlt_sqrt(
                    out.as_ref().get(.., ..nk),
                    out.as_ref().get(.., nk..),
                    1e-7,
                ));
            }
            black_box(&out);
        },
        0.3,
    )
}

fn main() {
    let t_start = Instant::now();
    let p32 = single_core_peak_gflops::<f32>();
    let p64 = single_core_peak_gflops::<f64>();

    let mut rows = Vec::new();
    for &(n_obs, k) in &[
        (2, 2),
        (5, 3),
        (10, 5),
        (20, 8),
        (30, 8),
        (10, 10),
        (20, 16),
        (30, 16),
    ] {
        rows.push(Row {
            kernel: if k >= 10 {
                "landmark QR (Basalt full width)".into()
            } else {
                "landmark QR".into()
            },
            size: format!("{n_obs} obs × {} pose cols", 6 * k),
            seconds_f32: landmark_qr::<f32>(n_obs, k),
            seconds_f64: landmark_qr::<f64>(n_obs, k),
            flops: qr_flops(n_obs, k),
        });
        if k < 10 {
            rows.push(Row {
                kernel: "landmark Schur factor (SC)".into(),
                size: format!("{n_obs} obs × {} pose cols", 6 * k),
                seconds_f32: landmark_sc::<f32>(n_obs, k),
                seconds_f64: landmark_sc::<f64>(n_obs, k),
                flops: sc_flops(n_obs, k),
            });
        }
    }
    print_table(
        "Landmark elimination: nullspace QR (3 Householder, compact WY on whole rows) and SC",
        &rows,
        p32,
        p64,
    );

    let mut rows = Vec::new();
    for &(np, nl, th) in &[
        (10, 200, 1),
        (17, 300, 1),
        (33, 400, 1),
        (17, 300, 2),
        (33, 400, 2),
    ] {
        let (t32, f) = rcs_accumulate::<f32, LandmarkBlock<f32>>(np, nl, th);
        let (t64, _) = rcs_accumulate::<f64, LandmarkBlock<f64>>(np, nl, th);
        rows.push(Row {
            kernel: format!(
                "RCS accumulate ({th} thread{})",
                if th > 1 { "s" } else { "" }
            ),
            size: format!("{} cols, {nl} landmarks", 6 * np),
            seconds_f32: t32,
            seconds_f64: t64,
            flops: f,
        });
    }
    for &(np, nl) in &[(10, 200), (33, 400)] {
        let (t32, _) = rcs_accumulate::<f32, SchurBlock<f32>>(np, nl, 1);
        let (t64, _) = rcs_accumulate::<f64, SchurBlock<f64>>(np, nl, 1);
        // the SC blocks only copy and scatter their factored H̃ (the Gram work is in factor):
        // the NS FLOP count makes the rate comparable in time with the NS rows, not a real rate
        let (_, f) = window::<f32, LandmarkBlock<f32>>(np, nl);
        rows.push(Row {
            kernel: "RCS accumulate SC blocks (1 thread; NS-equivalent FLOPs)".into(),
            size: format!("{} cols, {nl} landmarks", 6 * np),
            seconds_f32: t32,
            seconds_f64: t64,
            flops: f,
        });
    }
    for &(n_obs, k) in &[(10, 5), (20, 8), (30, 8)] {
        let (m, p) = (useful_rows(n_obs), (6 * k) as f64);
        rows.push(Row {
            kernel: "local Gram kernel only (1 block)".into(),
            size: format!("{n_obs} obs × {} pose cols", 6 * k),
            seconds_f32: local_gram::<f32>(n_obs, k),
            seconds_f64: local_gram::<f64>(n_obs, k),
            flops: m * p * (p + 1.0) + 2.0 * m * p,
        });
    }
    print_table(
        "Reduced camera system accumulation Σ(Q2ᵀJp)ᵀ(Q2ᵀJp)",
        &rows,
        p32,
        p64,
    );

    let mut rows = Vec::new();
    for &n in &[30, 48, 60, 80, 100, 150, 200] {
        let fl = (n * n * n) as f64 / 3.0 + 2.0 * (n * n) as f64;
        for (name, kind) in [
            ("nalgebra Cholesky", SolverKind::Nalgebra),
            ("faer LDLT", SolverKind::Faer),
        ] {
            rows.push(Row {
                kernel: format!("RCS solve {name}"),
                size: format!("n = {n}"),
                seconds_f32: solve::<f32>(n, kind),
                seconds_f64: solve::<f64>(n, kind),
                flops: fl,
            });
        }
    }
    print_table("Damped RCS solve", &rows, p32, p64);

    let mut rows = Vec::new();
    for &(m, n, nm) in &[(150, 60, 15), (300, 75, 15), (300, 75, 6), (600, 100, 21)] {
        rows.push(Row {
            kernel: "flat-QR marginalization".into(),
            size: format!("{m}×{n}, μ = {nm}"),
            seconds_f32: flat_qr_marg::<f32>(m, n, nm),
            seconds_f64: flat_qr_marg::<f64>(m, n, nm),
            flops: flat_qr_flops(m, n),
        });
        rows.push(Row {
            kernel: "faer QR of the same [J | r] (reference)".into(),
            size: format!("{m}×{n}"),
            seconds_f32: faer_qr::<f32>(m, n),
            seconds_f64: faer_qr::<f64>(m, n),
            flops: flat_qr_flops(m, n),
        });
        rows.push(Row {
            kernel: "SC marginalization (Hessian prior)".into(),
            size: format!("{m}×{n}, μ = {nm}"),
            seconds_f32: sc_marg::<f32>(m, n, nm, false),
            seconds_f64: sc_marg::<f64>(m, n, nm, false),
            flops: sc_marg_flops(m, n, nm) - ((n - nm).pow(3) as f64) / 3.0,
        });
        rows.push(Row {
            kernel: "SC marginalization + LDLT sqrt".into(),
            size: format!("{m}×{n}, μ = {nm}"),
            seconds_f32: sc_marg::<f32>(m, n, nm, true),
            seconds_f64: sc_marg::<f64>(m, n, nm, true),
            flops: sc_marg_flops(m, n, nm),
        });
    }
    print_table(
        "Marginalization of μ columns from stacked [J | r]",
        &rows,
        p32,
        p64,
    );
    println!(
        "\n(total bench time {:.0} s)",
        t_start.elapsed().as_secs_f64()
    );
}
