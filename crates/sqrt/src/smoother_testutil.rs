//! Shared helpers of the smoother-side tests: seeded random problems and f64 references.

use crate::SqrtScalar;
use crate::landmark::{LM_DIM, LandmarkBlock, POSE_DIM};
use crate::linearization::{LandmarkLinearization, SchurBlock};
use crate::rcs::{LocalSystem, RcsBlock};
use faer::{Mat, MatRef};
use nalgebra::{DMatrix, SMatrix, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn gauss(r: &mut ChaCha8Rng) -> f64 {
    // Box–Muller from two uniforms (keeps the helper dependency-free)
    let u: f64 = r.random_range(1e-12..1.0);
    let v: f64 = r.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// A random linearized landmark block over `k` pose slots (offsets `offs`) with `n_obs`
/// observations; observation i is seen from slot `i % k` and hosted in slot 0. `jl_scale`
/// scales the landmark columns (ill-conditioning).
pub fn random_block<S: SqrtScalar>(
    r: &mut ChaCha8Rng,
    n_obs: usize,
    offs: &[usize],
    jl_scale: [f64; 3],
) -> LandmarkBlock<S> {
    let k = offs.len();
    let mut b = LandmarkBlock::<S>::new(n_obs, offs).unwrap();
    for o in 0..n_obs {
        let jt = SMatrix::<S, 2, POSE_DIM>::from_fn(|_, _| S::c(gauss(r)));
        b.add_pose_jacobian(o, o % k, &jt);
        if o % k != 0 {
            let jh = SMatrix::<S, 2, POSE_DIM>::from_fn(|_, _| S::c(gauss(r)));
            b.add_pose_jacobian(o, 0, &jh);
        }
        let jl = SMatrix::<S, 2, 3>::from_fn(|_, c| S::c(gauss(r) * jl_scale[c]));
        b.set_landmark_jacobian(o, &jl);
        b.set_residual(o, &Vector2::new(S::c(gauss(r)), S::c(gauss(r))));
    }
    b
}

/// Relative Frobenius distance ‖a − b‖/max(‖b‖, tiny), in f64.
pub fn rel<S: SqrtScalar, T: SqrtScalar>(a: MatRef<'_, S>, b: MatRef<'_, T>) -> f64 {
    assert_eq!((a.nrows(), a.ncols()), (b.nrows(), b.ncols()));
    let (mut d, mut n) = (0.0, 0.0);
    for c in 0..a.ncols() {
        for i in 0..a.nrows() {
            let (x, y) = (a[(i, c)].f64(), b[(i, c)].f64());
            d += (x - y) * (x - y);
            n += y * y;
        }
    }
    d.sqrt() / n.sqrt().max(1e-300)
}

pub fn from_na(a: &DMatrix<f64>) -> Mat<f64> {
    Mat::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)])
}

/// Moore–Penrose pseudo-inverse of a symmetric PSD matrix (eigen, relative tolerance).
pub fn pinv_sym(h: &DMatrix<f64>, rel_tol: f64) -> DMatrix<f64> {
    let e = nalgebra::SymmetricEigen::new(h.clone());
    let smax = e.eigenvalues.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut d = DMatrix::<f64>::zeros(h.nrows(), h.nrows());
    for i in 0..h.nrows() {
        let s = e.eigenvalues[i];
        if s > rel_tol * smax {
            d[(i, i)] = 1.0 / s;
        }
    }
    &e.eigenvectors * d * e.eigenvectors.transpose()
}

/// Reference pseudo-Schur complement (f64) of `H = JᵀJ`, `b = Jᵀr` over the first `nm` columns.
pub fn pseudo_schur(
    j: &DMatrix<f64>,
    r: &DMatrix<f64>,
    nm: usize,
    rel_tol: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let h = j.transpose() * j;
    let b = j.transpose() * r;
    let n = h.nrows();
    let hmm = h.view((0, 0), (nm, nm)).into_owned();
    let hkm = h.view((nm, 0), (n - nm, nm)).into_owned();
    let p = pinv_sym(&hmm, rel_tol);
    let ht = h.view((nm, nm), (n - nm, n - nm)).into_owned() - &hkm * &p * hkm.transpose();
    let bt = b.view((nm, 0), (n - nm, 1)).into_owned() - &hkm * &p * b.view((0, 0), (nm, 1));
    (ht, bt)
}

/// The full symmetric local system `(H, b)` of an RCS block (from its lower triangle).
pub fn local_hb<S: SqrtScalar, B: RcsBlock<S>>(blk: &B, p: usize) -> (Mat<S>, Mat<S>) {
    let mut ls = LocalSystem::default();
    blk.local_system(&mut ls).unwrap();
    let h = Mat::from_fn(p, p, |i, j| {
        if j <= i {
            ls.h[i * ls.ld + j]
        } else {
            ls.h[j * ls.ld + i]
        }
    });
    (h, Mat::from_fn(p, 1, |i, _| ls.b[i]))
}

/// A factored Schur block of a copy of the linearized `blk` (landmark damping `lambda`).
pub fn schur_of<S: SqrtScalar>(blk: &LandmarkBlock<S>, lambda: S) -> SchurBlock<S> {
    let mut sc = SchurBlock::<S>::default();
    sc.block_mut().clone_from(blk);
    sc.factor_damped(lambda).unwrap();
    sc
}

/// Dense f64 oracle of the local Schur complement of a linearized block:
/// `H̃ = JpᵀJp − JpᵀJl (JlᵀJl + λI)⁻¹ JlᵀJp`, `b̃` likewise.
pub fn dense_schur<S: SqrtScalar>(blk: &LandmarkBlock<S>, lambda: f64) -> (Mat<f64>, Mat<f64>) {
    let (m, p) = (2 * blk.n_obs(), blk.n_pose_cols());
    let jp = DMatrix::from_fn(m, p, |i, c| blk.row(i)[c].f64());
    let jl = DMatrix::from_fn(m, LM_DIM, |i, c| blk.row(i)[blk.jl_col() + c].f64());
    let r = DMatrix::from_fn(m, 1, |i, _| blk.row(i)[blk.r_col()].f64());
    let hll = jl.transpose() * &jl + DMatrix::<f64>::identity(3, 3) * lambda;
    let inv = hll.try_inverse().unwrap();
    let hpl = jp.transpose() * &jl;
    let h = jp.transpose() * &jp - &hpl * &inv * hpl.transpose();
    let b = jp.transpose() * &r - &hpl * &inv * (jl.transpose() * &r);
    (from_na(&h), from_na(&b))
}

/// A stereo-like landmark block: hosted in slot 0 (cam0 of the host frame), observed by both
/// cameras of every pose slot (`n_obs = 2k`). Host-frame observations have zero pose Jacobian
/// (host = target, and cam0→cam1 of one frame cancels in one column block, as in Basalt); a
/// target observation adds `J_t` to its slot and `J_h = −J_t·A` (A near identity, the
/// relative-pose chain rule) to the host slot. The landmark Jacobian has two bearing columns
/// of unit scale and a weak inverse-distance column (`inv_dist_scale`); the two cameras of a
/// frame see nearly the same Jacobian.
pub fn stereo_block<S: SqrtScalar>(
    r: &mut ChaCha8Rng,
    offs: &[usize],
    inv_dist_scale: f64,
) -> LandmarkBlock<S> {
    let k = offs.len();
    let mut b = LandmarkBlock::<S>::new(2 * k, offs).unwrap();
    for slot in 0..k {
        let jl0 = SMatrix::<f64, 2, 3>::from_fn(|i, c| match c {
            2 => inv_dist_scale * gauss(r),
            _ => (if i == c { 1.0 } else { 0.0 }) + 0.3 * gauss(r),
        });
        let jt = SMatrix::<f64, 2, POSE_DIM>::from_fn(|_, _| gauss(r));
        let a = SMatrix::<f64, POSE_DIM, POSE_DIM>::from_fn(|i, j| {
            (if i == j { 1.0 } else { 0.0 }) + 0.1 * gauss(r)
        });
        for cam in 0..2 {
            let o = 2 * slot + cam;
            let jl = jl0 + SMatrix::<f64, 2, 3>::from_fn(|_, _| 0.05 * gauss(r));
            b.set_landmark_jacobian(o, &jl.map(S::c));
            if slot != 0 {
                let jt_c = jt + SMatrix::<f64, 2, POSE_DIM>::from_fn(|_, _| 0.05 * gauss(r));
                b.add_pose_jacobian(o, slot, &jt_c.map(S::c));
                b.add_pose_jacobian(o, 0, &(-(jt_c * a)).map(S::c));
            }
            b.set_residual(o, &Vector2::new(S::c(gauss(r)), S::c(gauss(r))));
        }
    }
    b
}

/// A window of `np` poses with `nl` stereo-like landmarks over 2–4 consecutive-ish poses
/// each (host first, shared pose columns), plus two minimal (2-observation) landmarks.
pub fn stereo_window<S: SqrtScalar>(seed: u64, np: usize, nl: usize) -> Vec<LandmarkBlock<S>> {
    let mut r = rng(seed);
    let mut v: Vec<LandmarkBlock<S>> = (0..nl)
        .map(|l| {
            let k = (2 + l % 3).min(np);
            let host = (l * 5) % np;
            let offs: Vec<usize> = (0..k).map(|i| 6 * ((host + 2 * i) % np)).collect();
            stereo_block::<S>(&mut r, &offs, [0.1, 0.03, 0.3][l % 3])
        })
        .collect();
    v.push(random_block::<S>(&mut r, 2, &[6, 0], [1.0, 1.0, 0.5]));
    v.push(random_block::<S>(&mut r, 2, &[12], [1.0, 1.0, 0.5]));
    v
}
