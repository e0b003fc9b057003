//! Identity tests of the filter kernels, f32 and f64, against f64 references.

use super::ekf::{
    ekf_augment_feature, ekf_clone, ekf_marginalize, ekf_propagate, ekf_update_joseph,
};
use super::sequential::{carlson_update, potter_update};
use super::srif::srif_update;
use super::*;
use crate::SqrtScalar;
use faer::{Col, Mat, MatRef};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

type M64 = Mat<f64>;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> M64 {
    Mat::from_fn(r, c, |_, _| rng.sample::<f64, _>(StandardNormal))
}

/// Upper-triangular U with diagonal log-spaced over `decades` (cond(P) ≈ 10^(2·decades)).
fn rand_upper(rng: &mut ChaCha8Rng, n: usize, decades: f64) -> M64 {
    let mut u = Mat::zeros(n, n);
    for j in 0..n {
        let d = 10f64.powf(-decades * j as f64 / (n.max(2) - 1) as f64);
        u[(j, j)] = d * (1.0 + 0.2 * rng.random::<f64>());
        for i in 0..j {
            u[(i, j)] = 0.3 * d * rng.sample::<f64, _>(StandardNormal);
        }
    }
    u
}

/// Jacobian touching the first `k` states, some rows with shorter support (staircase), rank ≤ `rank`.
fn rand_h(rng: &mut ChaCha8Rng, m: usize, n: usize, k: usize, rank: usize) -> M64 {
    let b = randn(rng, m, rank);
    let c = randn(rng, rank, n);
    let mut h = &b * &c;
    for i in 0..m {
        let t = if i % 3 == 1 {
            k / 2 + (i % (k / 2).max(1))
        } else {
            k
        };
        for j in t.min(n)..n {
            h[(i, j)] = 0.0;
        }
    }
    h
}

fn cast<S: SqrtScalar>(m: &M64) -> Mat<S> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| S::c(m[(i, j)]))
}

fn back<S: SqrtScalar>(m: MatRef<'_, S>) -> M64 {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)].f64())
}

fn cast_col<S: SqrtScalar>(c: &Col<f64>) -> Col<S> {
    Col::from_fn(c.nrows(), |i| S::c(c[i]))
}

fn back_col<S: SqrtScalar>(c: &Col<S>) -> Col<f64> {
    Col::from_fn(c.nrows(), |i| c[i].f64())
}

/// Rounds through `S` so that f32 references see the same inputs.
fn round<S: SqrtScalar>(m: &M64) -> M64 {
    back(cast::<S>(m).as_ref())
}

fn rel(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
    (a - b).norm_l2() / b.norm_l2().max(1e-300)
}

fn rel_col(a: &Col<f64>, b: &Col<f64>) -> f64 {
    (a - b).norm_l2() / b.norm_l2().max(1e-300)
}

fn utu(u: &M64) -> M64 {
    u.transpose() * u
}

fn tol<S: SqrtScalar>() -> f64 {
    if S::NAME == "f64" { 1e-9 } else { 1e-4 }
}

fn is_upper(u: &M64) -> bool {
    (0..u.ncols()).all(|j| (j + 1..u.nrows()).all(|i| u[(i, j)] == 0.0))
}

fn to_na(m: &M64) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

fn from_na(m: &DMatrix<f64>) -> M64 {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

// ---------------------------------------------------------------- P-QR (Lemma 1)

fn check_pqr<S: SqrtScalar>() {
    let mut g = rng(1);
    for &(m, n, rank) in &[(12, 5, 5), (40, 17, 17), (30, 20, 6), (9, 9, 9)] {
        let mut mm = rand_h(&mut g, m, n, n, rank);
        // a few rows with leading zeros too
        for j in 0..2.min(n) {
            mm[(0, j)] = 0.0;
        }
        let mm = round::<S>(&mm);
        let res = pqr(cast::<S>(&mm).as_ref());
        let q = back(res.q1.as_ref());
        let f = back(res.f.as_ref());
        let eye = M64::identity(m, m);
        let t = tol::<S>() * 10.0;
        assert!(
            rel((q.transpose() * &q).as_ref(), eye.as_ref()) < t,
            "Q₁ orthonormal"
        );
        for j in 0..n {
            for i in 0..j {
                assert_eq!(f[(i, j)], 0.0, "F lower triangular");
            }
        }
        let mut zf = M64::zeros(m, n);
        zf.as_mut().submatrix_mut(m - n, 0, n, n).copy_from(&f);
        assert!(
            rel((&q * &zf).as_ref(), mm.as_ref()) < t,
            "eq. 1: M = Q₁ [0; F] ({m}×{n} rank {rank})"
        );
        assert!(rel(utu(&f).as_ref(), utu(&mm).as_ref()) < t, "FᵀF = MᵀM");
        // Γ is a permutation
        let mut gs = res.gamma.clone();
        gs.sort();
        assert_eq!(gs, (0..m).collect::<Vec<_>>());
    }
}

#[test]
fn pqr_lemma1_f64() {
    check_pqr::<f64>();
}
#[test]
fn pqr_lemma1_f32() {
    check_pqr::<f32>();
}

#[test]
fn staircase_qr_skips_triangular_input() {
    let mut g = rng(2);
    let u = cast::<f64>(&rand_upper(&mut g, 37, 2.0));
    let mut a = u.clone();
    let mut buf =
        faer::dyn_stack::MemBuffer::new(staircase_qr_scratch::<f64>(37, 37, faer::Par::Seq));
    staircase_qr_in_place(
        a.as_mut(),
        37,
        faer::Par::Seq,
        faer::dyn_stack::MemStack::new(&mut buf),
    );
    assert!(a == u, "already upper triangular: no rotation applied");
}

// ---------------------------------------------------------------- updates

fn ekf_ref(p: &M64, h: &M64, r: &Col<f64>) -> (M64, Col<f64>) {
    // textbook form, nalgebra f64: P − PHᵀS⁻¹HP, K r
    let (pn, hn) = (to_na(p), to_na(h));
    let s = &hn * &pn * hn.transpose() + DMatrix::identity(h.nrows(), h.nrows());
    let sinv = s.try_inverse().expect("S invertible");
    let k = &pn * hn.transpose() * sinv;
    let pp = &pn - &k * &hn * &pn;
    let rn = nalgebra::DVector::from_fn(r.nrows(), |i, _| r[i]);
    let dx = &k * rn;
    (from_na(&pp), Col::from_fn(dx.len(), |i| dx[i]))
}

struct Case {
    u: M64,
    h: M64,
    r: Col<f64>,
}

fn cases<S: SqrtScalar>(seed: u64) -> Vec<Case> {
    let mut g = rng(seed);
    let big = S::NAME == "f64";
    // (n, m, touched k, rank, decades of U)
    let dims: &[(usize, usize, usize, usize, f64)] = &[
        (30, 12, 30, 12, 1.0),
        (40, 90, 33, 40, 1.5),
        (25, 60, 25, 7, 1.0),
        (50, 20, 44, 20, if big { 4.0 } else { 2.0 }),
        (20, 3, 9, 2, 1.0),
    ];
    dims.iter()
        .map(|&(n, m, k, rank, dec)| {
            let u = round::<S>(&rand_upper(&mut g, n, dec));
            let h = round::<S>(&rand_h(&mut g, m, n, k, rank));
            let r = Col::from_fn(m, |_| S::c(g.sample::<f64, _>(StandardNormal)).f64());
            Case { u, h, r }
        })
        .collect()
}

type UpdateFn<S> = fn(&mut Mat<S>, MatRef<'_, S>, faer::ColRef<'_, S>) -> Col<S>;

fn check_sqrt_update<S: SqrtScalar>(name: &str, f: UpdateFn<S>, keeps_upper: bool, seed: u64) {
    for (ci, c) in cases::<S>(seed).iter().enumerate() {
        let p = utu(&c.u);
        let (p_ref, dx_ref) = ekf_ref(&p, &c.h, &c.r);
        let mut u = cast::<S>(&c.u);
        let dx = back_col(&f(
            &mut u,
            cast::<S>(&c.h).as_ref(),
            cast_col::<S>(&c.r).as_ref(),
        ));
        let u = back(u.as_ref());
        if keeps_upper {
            assert!(is_upper(&u), "{name}: U stays upper triangular (case {ci})");
        }
        let ep = rel(utu(&u).as_ref(), p_ref.as_ref());
        let ex = rel_col(&dx, &dx_ref);
        assert!(
            ep < tol::<S>(),
            "{name} {}: UᵀU vs EKF P rel {ep:e} (case {ci})",
            S::NAME
        );
        assert!(
            ex < tol::<S>(),
            "{name} {}: δx vs EKF rel {ex:e} (case {ci})",
            S::NAME
        );
    }
}

fn pqr_fn<S: SqrtScalar>(u: &mut Mat<S>, h: MatRef<'_, S>, r: faer::ColRef<'_, S>) -> Col<S> {
    srf_update_pqr(u, h, r).expect("pqr update").0
}
fn llt_fn<S: SqrtScalar>(u: &mut Mat<S>, h: MatRef<'_, S>, r: faer::ColRef<'_, S>) -> Col<S> {
    srf_update_llt(u, h, r).expect("llt update").0
}
fn potter_fn<S: SqrtScalar>(u: &mut Mat<S>, h: MatRef<'_, S>, r: faer::ColRef<'_, S>) -> Col<S> {
    potter_update(u, h, r)
}
fn carlson_fn<S: SqrtScalar>(u: &mut Mat<S>, h: MatRef<'_, S>, r: faer::ColRef<'_, S>) -> Col<S> {
    carlson_update(u, h, r)
}

#[test]
fn srf_pqr_matches_ekf_f64() {
    check_sqrt_update::<f64>("P-QR", pqr_fn::<f64>, true, 10);
}
#[test]
fn srf_pqr_matches_ekf_f32() {
    check_sqrt_update::<f32>("P-QR", pqr_fn::<f32>, true, 10);
}
#[test]
fn srf_llt_matches_ekf_f64() {
    check_sqrt_update::<f64>("LLT", llt_fn::<f64>, true, 11);
}
#[test]
fn srf_llt_matches_ekf_f32() {
    check_sqrt_update::<f32>("LLT", llt_fn::<f32>, true, 11);
}
#[test]
fn potter_matches_ekf_f64() {
    check_sqrt_update::<f64>("Potter", potter_fn::<f64>, false, 12);
}
#[test]
fn potter_matches_ekf_f32() {
    check_sqrt_update::<f32>("Potter", potter_fn::<f32>, false, 12);
}
#[test]
fn carlson_matches_ekf_f64() {
    check_sqrt_update::<f64>("Carlson", carlson_fn::<f64>, true, 13);
}
#[test]
fn carlson_matches_ekf_f32() {
    check_sqrt_update::<f32>("Carlson", carlson_fn::<f32>, true, 13);
}

fn check_joseph<S: SqrtScalar>() {
    for (ci, c) in cases::<S>(14).iter().enumerate() {
        let p = round::<S>(&utu(&c.u));
        let (p_ref, dx_ref) = ekf_ref(&p, &c.h, &c.r);
        let mut ps = cast::<S>(&p);
        let dx = back_col(
            &ekf_update_joseph(
                &mut ps,
                cast::<S>(&c.h).as_ref(),
                cast_col::<S>(&c.r).as_ref(),
            )
            .expect("joseph"),
        );
        let ep = rel(back(ps.as_ref()).as_ref(), p_ref.as_ref());
        let ex = rel_col(&dx, &dx_ref);
        // the covariance-form EKF loses more digits than the square-root forms on bad P
        let t = if S::NAME == "f64" { 1e-8 } else { 1e-3 };
        assert!(
            ep < t && ex < t,
            "Joseph {}: P {ep:e} δx {ex:e} (case {ci})",
            S::NAME
        );
    }
}

#[test]
fn ekf_joseph_matches_textbook_f64() {
    check_joseph::<f64>();
}
#[test]
fn ekf_joseph_matches_textbook_f32() {
    check_joseph::<f32>();
}

fn check_srif<S: SqrtScalar>() {
    for (ci, c) in cases::<S>(15).iter().enumerate() {
        let p = utu(&c.u);
        let (p_ref, dx_ref) = ekf_ref(&p, &c.h, &c.r);
        // R = chol(P⁻¹)ᵀ, upper
        let lam = to_na(&p).try_inverse().expect("P invertible");
        let lam = (&lam + lam.transpose()) * 0.5;
        let l = nalgebra::Cholesky::new(lam).expect("Λ SPD").l();
        let mut rinfo = cast::<S>(&from_na(&l.transpose()));
        let (dx, _) = srif_update(
            &mut rinfo,
            cast::<S>(&c.h).as_ref(),
            cast_col::<S>(&c.r).as_ref(),
        )
        .expect("srif");
        let rr = back(rinfo.as_ref());
        assert!(is_upper(&rr));
        let pp = from_na(&to_na(&utu(&rr)).try_inverse().expect("Λ⁺ invertible"));
        let ep = rel(pp.as_ref(), p_ref.as_ref());
        let ex = rel_col(&back_col(&dx), &dx_ref);
        // SRIF works on Λ: its error grows with cond(R) (seed 000 Table III), so f32 is looser
        let t = if S::NAME == "f64" { 1e-8 } else { 2e-3 };
        assert!(
            ep < t && ex < t,
            "SRIF {}: P {ep:e} δx {ex:e} (case {ci})",
            S::NAME
        );
    }
}

#[test]
fn srif_matches_ekf_f64() {
    check_srif::<f64>();
}
#[test]
fn srif_matches_ekf_f32() {
    check_srif::<f32>();
}

fn check_mahalanobis<S: SqrtScalar>() {
    for c in cases::<S>(16) {
        let p = utu(&c.u);
        let (pn, hn) = (to_na(&p), to_na(&c.h));
        let s = &hn * &pn * hn.transpose() + DMatrix::identity(c.h.nrows(), c.h.nrows());
        let rn = nalgebra::DVector::from_fn(c.r.nrows(), |i, _| c.r[i]);
        let d_ref = (rn.transpose() * s.try_inverse().expect("S") * &rn)[(0, 0)];
        let d = mahalanobis(
            cast::<S>(&c.h).as_ref(),
            cast::<S>(&c.u).as_ref(),
            cast_col::<S>(&c.r).as_ref(),
        )
        .expect("mahalanobis")
        .f64();
        assert!(
            (d - d_ref).abs() / d_ref < tol::<S>() * 10.0,
            "{} d {d} vs {d_ref}",
            S::NAME
        );
        // eq. 28: H Uᵀ only over the touched columns
        let a = hut(cast::<S>(&c.h).as_ref(), cast::<S>(&c.u).as_ref());
        let full = &c.h * c.u.transpose();
        let k = a.ncols();
        assert!(rel(back(a.as_ref()).as_ref(), full.as_ref().subcols(0, k)) < tol::<S>());
        assert_eq!(full.as_ref().subcols(k, c.u.ncols() - k).norm_l2(), 0.0);
    }
}

#[test]
fn mahalanobis_matches_innovation_form_f64() {
    check_mahalanobis::<f64>();
}
#[test]
fn mahalanobis_matches_innovation_form_f32() {
    check_mahalanobis::<f32>();
}

#[test]
fn cond_f_diagnostics() {
    let c = &cases::<f64>(17)[1];
    let mut u = cast::<f64>(&c.u);
    let (_, info) = srf_update_pqr(&mut u, c.h.as_ref(), c.r.as_ref()).expect("update");
    // F from Lemma 1 on [HUᵀ; I] (eq. 11) — its exact condition number bounds the diagonal estimate
    let a = &c.h * c.u.transpose();
    let k = info.touched;
    let mut stack = M64::zeros(a.nrows() + k, k);
    stack
        .as_mut()
        .subrows_mut(0, a.nrows())
        .copy_from(a.as_ref().subcols(0, k));
    stack
        .as_mut()
        .subrows_mut(a.nrows(), k)
        .copy_from(M64::identity(k, k));
    let f = pqr(stack.as_ref()).f;
    let exact = cond_exact(f.as_ref());
    assert!(
        info.cond_f >= 1.0 && info.cond_f <= exact * (1.0 + 1e-9),
        "{} vs {exact}",
        info.cond_f
    );
    // σ(F)² = eig(I + AᵀA): cond(F)² = λmax/λmin
    let ev = to_na(
        &(M64::identity(k, k) + a.as_ref().subcols(0, k).transpose() * a.as_ref().subcols(0, k)),
    )
    .symmetric_eigenvalues();
    let want = (ev.max() / ev.min()).sqrt();
    assert!((exact - want).abs() / want < 1e-8);
}

// ---------------------------------------------------------------- propagation, cloning, marginalization

fn imu_case(seed: u64) -> (M64, M64, M64, M64) {
    let mut g = rng(seed);
    let n = 15 + 5 + 3 * 6 + 2 * 3; // IMU | calib | 3 clones | 2 features
    let u = rand_upper(&mut g, n, 1.5);
    let phi = M64::identity(15, 15) + randn(&mut g, 15, 15) * 0.1;
    let wh = rand_upper(&mut g, 15, 1.0) * 0.05;
    let w = utu(&wh);
    (u, phi, wh, w)
}

fn check_propagation<S: SqrtScalar>() {
    let (u, phi, wh, _) = imu_case(20);
    let (u, phi, wh) = (round::<S>(&u), round::<S>(&phi), round::<S>(&wh));
    let w = utu(&wh);
    let n = u.nrows();
    let at = 20;
    for source in [CloneSource::Propagated, CloneSource::Previous] {
        let spec = CloneSpec {
            src: 0..6,
            at,
            source,
        };
        // EKF reference
        let mut p = utu(&u);
        let p_ref = match source {
            CloneSource::Propagated => {
                ekf_propagate(&mut p, phi.as_ref(), w.as_ref());
                ekf_clone(p.as_ref(), 0..6, at)
            }
            CloneSource::Previous => {
                let mut pc = ekf_clone(p.as_ref(), 0..6, at);
                ekf_propagate(&mut pc, phi.as_ref(), w.as_ref());
                pc
            }
        };
        let (us, phis, whs) = (cast::<S>(&u), cast::<S>(&phi), cast::<S>(&wh));
        // the tall stack (eq. 18, QR skipped) already squares to the EKF covariance
        let stack =
            back(propagate_stack(us.as_ref(), phis.as_ref(), whs.as_ref(), Some(&spec)).as_ref());
        assert_eq!(stack.shape(), (n + 15, n + 6));
        assert!(
            rel(utu(&stack).as_ref(), p_ref.as_ref()) < tol::<S>(),
            "{source:?} stack"
        );
        let up = back(propagate_qr(us.as_ref(), phis.as_ref(), whs.as_ref(), Some(&spec)).as_ref());
        assert!(is_upper(&up));
        let e = rel(utu(&up).as_ref(), p_ref.as_ref());
        assert!(
            e < tol::<S>(),
            "{} {source:?} propagate+clone rel {e:e}",
            S::NAME
        );
        // in place (buffers swapped): the same factor, also when `u` and the spare are reused
        let mut ui = us.clone();
        let mut spare = Mat::<S>::zeros(3, 3);
        let mut buf =
            faer::dyn_stack::MemBuffer::new(propagate_scratch::<S>(n, 15, 6, faer::Par::Seq));
        propagate_in_place(
            &mut ui,
            &mut spare,
            phis.as_ref(),
            whs.as_ref(),
            Some(&spec),
            None,
            faer::Par::Seq,
            faer::dyn_stack::MemStack::new(&mut buf),
        );
        assert!(back(ui.as_ref()) == up, "{source:?} propagate_in_place");
        // with a coupling `j·δx[c]` of the clone: the EKF's P with the clone's rows/columns
        // augmented by j·P[c, ·]
        let (c, j) = (15, [0.3, -0.2, 0.1, 0.05, 0.02, -0.04]);
        let mut uc = us.clone();
        let jc = j.map(S::c);
        propagate_in_place(
            &mut uc,
            &mut spare,
            phis.as_ref(),
            whs.as_ref(),
            Some(&spec),
            Some((c, &jc[..])),
            faer::Par::Seq,
            faer::dyn_stack::MemStack::new(&mut buf),
        );
        let mut t = M64::zeros(n + 6, n + 6);
        for i in 0..n + 6 {
            t[(i, i)] = 1.0;
        }
        for (k, &jk) in j.iter().enumerate() {
            t[(at + k, c)] = jk;
        }
        let pc = &t * &p_ref * t.transpose();
        let e = rel(utu(&back(uc.as_ref())).as_ref(), pc.as_ref());
        assert!(e < tol::<S>(), "{source:?} coupled clone {e:e}");
        // Algorithm 1: + marginalize the oldest clone (followed by the features) in the same QR
        let oldest: Vec<usize> = (at + 18..at + 24).collect();
        let um = back(
            propagate_clone_marginalize(
                us.as_ref(),
                phis.as_ref(),
                whs.as_ref(),
                Some(&spec),
                &oldest,
            )
            .as_ref(),
        );
        assert!(is_upper(&um));
        let pm = ekf_marginalize(p_ref.as_ref(), &oldest);
        assert!(
            rel(utu(&um).as_ref(), pm.as_ref()) < tol::<S>(),
            "{source:?} + marginalize"
        );
    }
    // eq. 8 without cloning
    let up = back(
        propagate_qr(
            cast::<S>(&u).as_ref(),
            cast::<S>(&phi).as_ref(),
            cast::<S>(&wh).as_ref(),
            None,
        )
        .as_ref(),
    );
    let mut p = utu(&u);
    ekf_propagate(&mut p, phi.as_ref(), w.as_ref());
    assert!(is_upper(&up) && up.nrows() == n);
    assert!(rel(utu(&up).as_ref(), p.as_ref()) < tol::<S>());
}

#[test]
fn propagation_with_cloning_matches_ekf_f64() {
    check_propagation::<f64>();
}
#[test]
fn propagation_with_cloning_matches_ekf_f32() {
    check_propagation::<f32>();
}

fn check_marginalize<S: SqrtScalar>() {
    let (u, ..) = imu_case(21);
    let u = round::<S>(&u);
    let n = u.nrows();
    let p = utu(&u);
    let drops: Vec<Vec<usize>> = vec![
        vec![20, 21, 22, 23, 24, 25], // a clone in the middle
        vec![3, 17, 30, n - 1],       // scattered
        (n - 6..n).collect(),         // trailing features: no QR
        vec![],
    ];
    for d in drops {
        let mut a = cast::<S>(&u);
        let mut buf =
            faer::dyn_stack::MemBuffer::new(marginalize_scratch::<S>(n, n, faer::Par::Seq));
        marginalize_in_place(
            &mut a,
            &d,
            faer::Par::Seq,
            faer::dyn_stack::MemStack::new(&mut buf),
        );
        let a = back(a.as_ref());
        assert!(is_upper(&a) && a.nrows() == n - d.len());
        let pm = ekf_marginalize(p.as_ref(), &d);
        assert!(
            rel(utu(&a).as_ref(), pm.as_ref()) < tol::<S>(),
            "drop {d:?}"
        );
        if d.first().is_some_and(|&f| f == n - d.len()) || d.is_empty() {
            // trailing columns: exactly the leading block of U, no rotation
            assert!(
                a == u
                    .as_ref()
                    .submatrix(0, 0, n - d.len(), n - d.len())
                    .to_owned()
            );
        }
    }
}

#[test]
fn marginalization_matches_dropping_f64() {
    check_marginalize::<f64>();
}
#[test]
fn marginalization_matches_dropping_f32() {
    check_marginalize::<f32>();
}

// ---------------------------------------------------------------- SLAM initialization

/// [`slam_initialize_in_place`] wrapped like [`slam_initialize`].
fn slam_init_in_place<S: SqrtScalar>(
    u: MatRef<'_, S>,
    hx: MatRef<'_, S>,
    hf: MatRef<'_, S>,
    r: faer::ColRef<'_, S>,
) -> Result<SlamInit<S>, FilterError> {
    let (m, p) = hf.shape();
    let n = u.nrows();
    let (mut u, mut hx, mut hf, mut r) = (u.to_owned(), hx.to_owned(), hf.to_owned(), r.to_owned());
    let mut df = Col::<S>::zeros(p);
    let mut buf = faer::dyn_stack::MemBuffer::new(slam_initialize_scratch::<S>(n, m, p));
    slam_initialize_in_place(
        &mut u,
        hx.as_mut(),
        hf.as_mut(),
        r.as_mut(),
        df.as_mut(),
        faer::dyn_stack::MemStack::new(&mut buf),
    )?;
    Ok(SlamInit {
        u,
        df,
        h_null: hx.as_ref().subrows(0, m - p).to_owned(),
        r_null: r.as_ref().subrows(0, m - p).to_owned(),
    })
}

type SlamFn<S> = fn(
    MatRef<'_, S>,
    MatRef<'_, S>,
    MatRef<'_, S>,
    faer::ColRef<'_, S>,
) -> Result<SlamInit<S>, FilterError>;

fn check_slam<S: SqrtScalar>(init_fn: SlamFn<S>) {
    let mut g = rng(30);
    let n = 32;
    let m = 10;
    let u = round::<S>(&rand_upper(&mut g, n, 1.0));
    let mut hx = rand_h(&mut g, m, n, 26, m);
    for i in 0..m {
        for j in 0..15 {
            hx[(i, j)] = 0.0; // MSCKF-like: no IMU columns
        }
    }
    let hx = round::<S>(&hx);
    let hf = round::<S>(&randn(&mut g, m, 3));
    let r = Col::from_fn(m, |_| S::c(g.sample::<f64, _>(StandardNormal)).f64());
    let init = init_fn(
        cast::<S>(&u).as_ref(),
        cast::<S>(&hx).as_ref(),
        cast::<S>(&hf).as_ref(),
        cast_col::<S>(&r).as_ref(),
    )
    .expect("slam init");
    // independent reference: G = (H_fᵀH_f)⁻¹H_fᵀ, P_fx = −G H_x P, P_ff = G (H_x P H_xᵀ + I) Gᵀ
    let p = utu(&u);
    let (pn, hxn, hfn) = (to_na(&p), to_na(&hx), to_na(&hf));
    let gm = (hfn.transpose() * &hfn).try_inverse().expect("HfᵀHf") * hfn.transpose();
    let rn = nalgebra::DVector::from_fn(m, |i, _| r[i]);
    let gh = &gm * &hxn;
    let pfx = -(&gh * &pn);
    let pff = &gh * &pn * gh.transpose() + &gm * gm.transpose();
    let mut pa = DMatrix::zeros(n + 3, n + 3);
    pa.view_mut((0, 0), (n, n)).copy_from(&pn);
    pa.view_mut((n, 0), (3, n)).copy_from(&pfx);
    pa.view_mut((0, n), (n, 3)).copy_from(&pfx.transpose());
    pa.view_mut((n, n), (3, 3)).copy_from(&pff);
    let pa = from_na(&pa);
    let ua = back(init.u.as_ref());
    assert!(is_upper(&ua), "U′ upper triangular without QR");
    let e = rel(utu(&ua).as_ref(), pa.as_ref());
    assert!(
        e < tol::<S>() * 10.0,
        "{} SLAM init vs EKF augmentation {e:e}",
        S::NAME
    );
    let df_ref = &gm * &rn;
    let df = back_col(&init.df);
    assert!(rel_col(&df, &Col::from_fn(3, |i| df_ref[i])) < tol::<S>() * 10.0);
    // nullspace rows: [H_null r_null]ᵀ[H_null r_null] = Eᵀ (I − H_f G) E with E = [H_x r]
    let mut en = DMatrix::zeros(m, n + 1);
    en.view_mut((0, 0), (m, n)).copy_from(&hxn);
    en.set_column(n, &rn);
    let proj = DMatrix::identity(m, m) - &hfn * &gm;
    let want = from_na(&(en.transpose() * proj * &en));
    let mut got = M64::zeros(m - 3, n + 1);
    got.as_mut()
        .subcols_mut(0, n)
        .copy_from(back(init.h_null.as_ref()));
    for i in 0..m - 3 {
        got[(i, n)] = init.r_null[i].f64();
    }
    assert!(
        rel(utu(&got).as_ref(), want.as_ref()) < tol::<S>() * 10.0,
        "nullspace rows"
    );
    // the EKF baseline's augmentation agrees with the same reference
    let (pe, dfe, _, _) = ekf_augment_feature(
        cast::<S>(&p).as_ref(),
        cast::<S>(&hx).as_ref(),
        cast::<S>(&hf).as_ref(),
        cast_col::<S>(&r).as_ref(),
    )
    .expect("ekf augment");
    assert!(rel(back(pe.as_ref()).as_ref(), pa.as_ref()) < tol::<S>() * 10.0);
    assert!(rel_col(&back_col(&dfe), &df) < tol::<S>() * 10.0);
    // the SRF update with the nullspace rows then equals the EKF update of the augmented state
    let mut hn = M64::zeros(m - 3, n + 3);
    hn.as_mut()
        .subcols_mut(0, n)
        .copy_from(back(init.h_null.as_ref()));
    let rn2 = back_col(&init.r_null);
    let (p2, _) = ekf_ref(&utu(&ua), &hn, &rn2);
    let mut u2 = init.u.clone();
    srf_update_pqr(&mut u2, cast::<S>(&hn).as_ref(), init.r_null.as_ref()).expect("update");
    let u2 = back(u2.as_ref());
    assert!(rel(utu(&u2).as_ref(), p2.as_ref()) < tol::<S>() * 10.0);
    // new feature untouched by the update (eq. 29): its rows of U are unchanged
    assert!(u2.as_ref().subrows(n, 3) == ua.as_ref().subrows(n, 3));
}

#[test]
fn slam_init_matches_ekf_augmentation_f64() {
    check_slam::<f64>(slam_initialize);
}
#[test]
fn slam_init_matches_ekf_augmentation_f32() {
    check_slam::<f32>(slam_initialize);
}
#[test]
fn slam_init_in_place_matches_ekf_augmentation_f64() {
    check_slam::<f64>(slam_init_in_place);
}
#[test]
fn slam_init_in_place_matches_ekf_augmentation_f32() {
    check_slam::<f32>(slam_init_in_place);
}

#[test]
fn slam_init_rejects_singular_feature_jacobian() {
    let mut g = rng(31);
    let u = rand_upper(&mut g, 10, 0.5);
    let hx = randn(&mut g, 6, 10);
    let mut hf = randn(&mut g, 6, 3);
    for i in 0..6 {
        hf[(i, 2)] = 2.0 * hf[(i, 0)] - hf[(i, 1)];
    }
    let r = Col::from_fn(6, |i| i as f64);
    for f in [slam_initialize, slam_init_in_place] as [SlamFn<f64>; 2] {
        let res = f(u.as_ref(), hx.as_ref(), hf.as_ref(), r.as_ref());
        assert!(matches!(
            res,
            Err(FilterError::SingularFeatureJacobian { .. })
        ));
    }
}

#[test]
fn update_rejects_non_finite_input() {
    let mut g = rng(32);
    let mut u = rand_upper(&mut g, 8, 0.5);
    let mut h = randn(&mut g, 4, 8);
    h[(1, 2)] = f64::NAN;
    let r = Col::from_fn(4, |_| 1.0);
    assert!(srf_update_pqr(&mut u.clone(), h.as_ref(), r.as_ref()).is_err());
    assert!(srf_update_llt(&mut u, h.as_ref(), r.as_ref()).is_err());
}

fn check_deep_staircase<S: SqrtScalar>() {
    // m ≫ n: the staircase QR takes its widest panels (PANEL_MAX) here
    let mut g = rng(40);
    let (n, m) = (70, 700);
    let u = round::<S>(&rand_upper(&mut g, n, 1.0));
    let h = round::<S>(&rand_h(&mut g, m, n, n, n));
    let r = Col::from_fn(m, |_| S::c(g.sample::<f64, _>(StandardNormal)).f64());
    // information-form reference: P − PHᵀS⁻¹HP cancels badly when m ≫ n shrinks P by orders
    let (pn, hn) = (to_na(&utu(&u)), to_na(&h));
    let pp = (pn.try_inverse().expect("P") + hn.transpose() * &hn)
        .try_inverse()
        .expect("P⁺");
    let rn = nalgebra::DVector::from_fn(m, |i, _| r[i]);
    let dxn = &pp * hn.transpose() * rn;
    let (p_ref, dx_ref) = (from_na(&pp), Col::from_fn(n, |i| dxn[i]));
    let mut us = cast::<S>(&u);
    let (dx, _) =
        srf_update_pqr(&mut us, cast::<S>(&h).as_ref(), cast_col::<S>(&r).as_ref()).expect("pqr");
    let us = back(us.as_ref());
    assert!(is_upper(&us));
    let ep = rel(utu(&us).as_ref(), p_ref.as_ref());
    let ex = rel_col(&back_col(&dx), &dx_ref);
    assert!(
        ep < tol::<S>() && ex < tol::<S>(),
        "{}: P {ep:e} δx {ex:e}",
        S::NAME
    );
}

#[test]
fn srf_pqr_deep_staircase_f64() {
    check_deep_staircase::<f64>();
}
#[test]
fn srf_pqr_deep_staircase_f32() {
    check_deep_staircase::<f32>();
}
