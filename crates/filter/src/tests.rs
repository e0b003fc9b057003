//! One propagation with cloning, one update, one marginalization and one SLAM initialization
//! of the square-root forms equal the f64 EKF on the same inputs (UᵀU vs P and δx: 1e-9
//! relative in f64, 1e-4 in f32); P-QR and LLT updates equal each other.

use crate::UpdateKind;
use crate::cov::Cov;
use faer::{Col, Mat};
use sqrt::SqrtScalar;

/// Deterministic pseudo-random numbers in [−1, 1).
pub(crate) struct Lcg(pub(crate) u64);
impl Lcg {
    pub(crate) fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

fn cast<S: SqrtScalar>(m: &Mat<f64>) -> Mat<S> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| S::c(m[(i, j)]))
}

pub(crate) fn rel(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut d, mut s) = (0.0, 0.0);
    for (ra, rb) in a.iter().zip(b) {
        for (x, y) in ra.iter().zip(rb) {
            d += (x - y) * (x - y);
            s += y * y;
        }
    }
    (d / s.max(1e-300)).sqrt()
}

pub(crate) fn rel_col<S: SqrtScalar>(a: &Col<S>, b: &Col<f64>) -> f64 {
    let (mut d, mut s) = (0.0, 0.0);
    for i in 0..b.nrows() {
        d += (a[i].f64() - b[i]).powi(2);
        s += b[i] * b[i];
    }
    (d / s.max(1e-300)).sqrt()
}

pub(crate) fn tol<S: SqrtScalar>() -> f64 {
    if S::NAME == "f64" { 1e-9 } else { 1e-4 }
}

/// A filter-shaped state: 15 IMU + 1 t_d + 14 calibration + 3 clones, random correlations.
fn setup<S: SqrtScalar>(kind: UpdateKind, g: &mut Lcg) -> (Cov<S>, Cov<f64>, usize) {
    let n = 15 + 1 + 14 + 18;
    let sig: Vec<f64> = (0..n).map(|i| 0.01 + 0.05 * (i % 7) as f64).collect();
    let mut a = Cov::<S>::from_sigmas(&sig, kind);
    let mut b = Cov::<f64>::from_sigmas(&sig, UpdateKind::Ekf);
    // correlate by one random update shared by both
    let h = Mat::<f64>::from_fn(20, n, |_, _| g.next());
    let r = Col::<f64>::from_fn(20, |_| g.next());
    a.update(
        cast::<S>(&h).as_ref(),
        Col::from_fn(20, |i| S::c(r[i])).as_ref(),
    )
    .unwrap();
    b.update(h.as_ref(), r.as_ref()).unwrap();
    (a, b, n)
}

fn check_all<S: SqrtScalar>(kind: UpdateKind) {
    let mut g = Lcg(42);
    let (mut a, mut b, n) = setup::<S>(kind, &mut g);
    assert!(rel(&a.covariance(), &b.covariance()) < tol::<S>());
    // propagation with cloning and the time-offset column
    let phi = Mat::<f64>::from_fn(15, 15, |i, j| if i == j { 1.0 } else { 0.1 * g.next() });
    let w = Mat::<f64>::from_fn(15, 15, |i, j| {
        if i <= j {
            0.01 * g.next() + if i == j { 0.02 } else { 0.0 }
        } else {
            0.0
        }
    });
    let q = w.transpose() * &w;
    let j = [0.3, -0.2, 0.1, 0.05, 0.02, -0.04];
    let at = 30;
    a.propagate_clone(
        cast::<S>(&phi).as_ref(),
        cast::<S>(&w).as_ref(),
        cast::<S>(&q).as_ref(),
        at,
        Some((15, j.map(S::c))),
    )
    .unwrap();
    b.propagate_clone(phi.as_ref(), w.as_ref(), q.as_ref(), at, Some((15, j)))
        .unwrap();
    assert_eq!(a.dim(), n + 6);
    let e = rel(&a.covariance(), &b.covariance());
    assert!(e < tol::<S>(), "{kind:?} {}: propagation {e:e}", S::NAME);
    // update touching the IMU, calibration and two clones
    let m = 30;
    let h = Mat::<f64>::from_fn(m, n + 6, |i, c| {
        if c < 42 && (c + i) % 3 != 0 {
            g.next()
        } else {
            0.0
        }
    });
    let r = Col::<f64>::from_fn(m, |_| g.next());
    let (dxa, _) = a
        .update(
            cast::<S>(&h).as_ref(),
            Col::from_fn(m, |i| S::c(r[i])).as_ref(),
        )
        .unwrap();
    let (dxb, _) = b.update(h.as_ref(), r.as_ref()).unwrap();
    let e = rel(&a.covariance(), &b.covariance());
    assert!(e < tol::<S>(), "{kind:?} {}: update {e:e}", S::NAME);
    let e = rel_col(&dxa, &dxb);
    assert!(e < tol::<S>(), "{kind:?} {}: δx {e:e}", S::NAME);
    // Mahalanobis distance
    let hm = Mat::<f64>::from_fn(5, n + 6, |_, c| if c < 36 { g.next() } else { 0.0 });
    let rm = Col::<f64>::from_fn(5, |_| g.next());
    let da = a
        .mahalanobis(
            cast::<S>(&hm).as_ref(),
            Col::from_fn(5, |i| S::c(rm[i])).as_ref(),
        )
        .unwrap();
    let db = b.mahalanobis(hm.as_ref(), rm.as_ref()).unwrap();
    assert!((da - db).abs() / db < tol::<S>() * 10.0, "{da} vs {db}");
    // SLAM initialization (feature appended last)
    let hx = Mat::<f64>::from_fn(8, n + 6, |_, c| if c < 40 { g.next() } else { 0.0 });
    let hf = Mat::<f64>::from_fn(8, 3, |_, _| g.next());
    let rs = Col::<f64>::from_fn(8, |_| g.next());
    let fa = a
        .append_feature(
            cast::<S>(&hx).as_ref(),
            cast::<S>(&hf).as_ref(),
            Col::from_fn(8, |i| S::c(rs[i])).as_ref(),
        )
        .unwrap();
    let fb = b
        .append_feature(hx.as_ref(), hf.as_ref(), rs.as_ref())
        .unwrap();
    assert_eq!(a.dim(), n + 9);
    let e = rel(&a.covariance(), &b.covariance());
    assert!(e < tol::<S>(), "{kind:?} {}: SLAM init {e:e}", S::NAME);
    assert!(rel_col(&fa.df, &fb.df) < tol::<S>());
    // marginalization of the oldest clone (last clone block, before the feature)
    let drop: Vec<usize> = (at + 12..at + 18).collect();
    a.marginalize(&drop);
    b.marginalize(&drop);
    assert_eq!(a.dim(), n + 3);
    let e = rel(&a.covariance(), &b.covariance());
    assert!(
        e < tol::<S>(),
        "{kind:?} {}: marginalization {e:e}",
        S::NAME
    );
}

#[test]
fn srf_pqr_equals_ekf_f64() {
    check_all::<f64>(UpdateKind::Pqr);
}

#[test]
fn srf_llt_equals_ekf_f64() {
    check_all::<f64>(UpdateKind::Llt);
}

#[test]
fn srf_pqr_equals_ekf_f32() {
    check_all::<f32>(UpdateKind::Pqr);
}

#[test]
fn srf_llt_equals_ekf_f32() {
    check_all::<f32>(UpdateKind::Llt);
}

#[test]
fn pqr_equals_llt() {
    let mut g = Lcg(7);
    let (mut a, _, n) = setup::<f64>(UpdateKind::Pqr, &mut g);
    let mut g2 = Lcg(7);
    let (mut b, _, _) = setup::<f64>(UpdateKind::Llt, &mut g2);
    let h = Mat::<f64>::from_fn(12, n, |_, c| if c < 30 { g.next() } else { 0.0 });
    let r = Col::<f64>::from_fn(12, |_| g.next());
    let (dxa, _) = a.update(h.as_ref(), r.as_ref()).unwrap();
    let (dxb, _) = b.update(h.as_ref(), r.as_ref()).unwrap();
    assert!(rel(&a.covariance(), &b.covariance()) < 1e-10);
    let dxb64 = Col::<f64>::from_fn(n, |i| dxb[i]);
    assert!(rel_col(&dxa, &dxb64) < 1e-10);
}

#[test]
fn srif_equals_ekf_f64() {
    check_all::<f64>(UpdateKind::Srif);
}

#[test]
fn srif_equals_ekf_f32() {
    check_all::<f32>(UpdateKind::Srif);
}

/// The SRIF's implicit newest clone through a whole filter cycle: the first clone without
/// propagation, updates on it, a propagation that makes it explicit (with the time-offset
/// coupling), a SLAM initialization and the marginalization of that clone, each step against
/// the EKF.
fn srif_cycle<S: SqrtScalar>() {
    let mut g = Lcg(11);
    let n0 = 15 + 1 + 14;
    let sig: Vec<f64> = (0..n0).map(|i| 0.02 + 0.04 * (i % 5) as f64).collect();
    let mut a = Cov::<S>::from_sigmas(&sig, UpdateKind::Srif);
    let mut b = Cov::<f64>::from_sigmas(&sig, UpdateKind::Ekf);
    let at = 30;
    let step = |a: &Cov<S>, b: &Cov<f64>, what: &str| {
        assert_eq!(a.dim(), b.dim(), "{what}");
        let e = rel(&a.covariance(), &b.covariance());
        assert!(e < tol::<S>() * 10.0, "SRIF {} {what}: {e:e}", S::NAME);
    };
    let eye = Mat::<f64>::from_fn(15, 15, |i, j| if i == j { 1.0 } else { 0.0 });
    let zero = Mat::<f64>::zeros(15, 15);
    let j0 = [0.2, -0.1, 0.3, 0.01, -0.02, 0.03];
    a.propagate_clone(
        cast::<S>(&eye).as_ref(),
        cast::<S>(&zero).as_ref(),
        cast::<S>(&zero).as_ref(),
        at,
        Some((15, j0.map(S::c))),
    )
    .unwrap();
    b.propagate_clone(
        eye.as_ref(),
        zero.as_ref(),
        zero.as_ref(),
        at,
        Some((15, j0)),
    )
    .unwrap();
    step(&a, &b, "first clone");
    let upd = |a: &mut Cov<S>, b: &mut Cov<f64>, g: &mut Lcg, m: usize, what: &str| {
        let n = b.dim();
        let h = Mat::<f64>::from_fn(
            m,
            n,
            |i, c| if (c + 2 * i) % 4 != 1 { g.next() } else { 0.0 },
        );
        let r = Col::<f64>::from_fn(m, |_| g.next());
        let (dxa, _) = a
            .update(
                cast::<S>(&h).as_ref(),
                Col::from_fn(m, |i| S::c(r[i])).as_ref(),
            )
            .unwrap();
        let (dxb, _) = b.update(h.as_ref(), r.as_ref()).unwrap();
        let e = rel_col(&dxa, &dxb);
        assert!(e < tol::<S>() * 10.0, "SRIF {} {what} δx: {e:e}", S::NAME);
        let hm = Mat::<f64>::from_fn(4, n, |_, _| g.next());
        let rm = Col::<f64>::from_fn(4, |_| g.next());
        let da = a
            .mahalanobis(
                cast::<S>(&hm).as_ref(),
                Col::from_fn(4, |i| S::c(rm[i])).as_ref(),
            )
            .unwrap();
        let db = b.mahalanobis(hm.as_ref(), rm.as_ref()).unwrap();
        assert!(
            (da - db).abs() / db < tol::<S>() * 100.0,
            "{what}: {da} vs {db}"
        );
    };
    upd(&mut a, &mut b, &mut g, 25, "first update");
    step(&a, &b, "first update");
    for round in 0..2 {
        let phi = Mat::<f64>::from_fn(15, 15, |i, j| if i == j { 1.0 } else { 0.05 * g.next() });
        let w = Mat::<f64>::from_fn(15, 15, |i, j| {
            if i < j {
                0.005 * g.next()
            } else if i == j {
                0.03
            } else {
                0.0
            }
        });
        let q = w.transpose() * &w;
        let jt = [
            g.next(),
            g.next(),
            g.next(),
            0.1 * g.next(),
            0.1 * g.next(),
            0.1 * g.next(),
        ];
        a.propagate_clone(
            cast::<S>(&phi).as_ref(),
            cast::<S>(&w).as_ref(),
            cast::<S>(&q).as_ref(),
            at,
            Some((15, jt.map(S::c))),
        )
        .unwrap();
        b.propagate_clone(phi.as_ref(), w.as_ref(), q.as_ref(), at, Some((15, jt)))
            .unwrap();
        step(&a, &b, &format!("propagation {round}"));
        upd(&mut a, &mut b, &mut g, 30, &format!("update {round}"));
        step(&a, &b, &format!("update {round}"));
    }
    // SLAM feature, then drop the oldest clone (explicit) and the feature
    let n = b.dim();
    let hx = Mat::<f64>::from_fn(6, n, |_, c| if c < at + 12 { g.next() } else { 0.0 });
    let hf = Mat::<f64>::from_fn(6, 3, |_, _| g.next());
    let rs = Col::<f64>::from_fn(6, |_| g.next());
    let fa = a
        .append_feature(
            cast::<S>(&hx).as_ref(),
            cast::<S>(&hf).as_ref(),
            Col::from_fn(6, |i| S::c(rs[i])).as_ref(),
        )
        .unwrap();
    let fb = b
        .append_feature(hx.as_ref(), hf.as_ref(), rs.as_ref())
        .unwrap();
    step(&a, &b, "SLAM init");
    assert!(rel_col(&fa.df, &fb.df) < tol::<S>() * 10.0);
    let hn = Mat::<f64>::from_fn(fb.h_null.nrows(), n, |i, j| fa.h_null[(i, j)].f64());
    let e: f64 = (0..hn.nrows())
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .map(|(i, j)| (hn[(i, j)] - fb.h_null[(i, j)]).abs())
        .fold(0.0, f64::max);
    assert!(e < tol::<S>() * 100.0, "nullspace rows {e:e}");
    let drop: Vec<usize> = (at + 12..at + 18).chain(n..n + 3).collect();
    a.marginalize(&drop);
    b.marginalize(&drop);
    step(&a, &b, "marginalization");
    // dropping the implicit (newest) clone forgets it
    let drop: Vec<usize> = (at..at + 6).collect();
    a.marginalize(&drop);
    b.marginalize(&drop);
    step(&a, &b, "newest clone dropped");
}

#[test]
fn srif_cycle_equals_ekf_f64() {
    srif_cycle::<f64>();
}

#[test]
fn srif_cycle_equals_ekf_f32() {
    srif_cycle::<f32>();
}

/// A negative control for the cycle: without the time-offset coupling of the implicit clone the
/// SRIF and the EKF disagree, so the comparison above can fail.
#[test]
fn srif_without_td_coupling_differs() {
    let sig: Vec<f64> = (0..30).map(|i| 0.02 + 0.04 * (i % 5) as f64).collect();
    let mut a = Cov::<f64>::from_sigmas(&sig, UpdateKind::Srif);
    let mut b = Cov::<f64>::from_sigmas(&sig, UpdateKind::Ekf);
    let eye = Mat::<f64>::from_fn(15, 15, |i, j| if i == j { 1.0 } else { 0.0 });
    let zero = Mat::<f64>::zeros(15, 15);
    let j0 = [0.2, -0.1, 0.3, 0.01, -0.02, 0.03];
    a.propagate_clone(eye.as_ref(), zero.as_ref(), zero.as_ref(), 30, None)
        .unwrap();
    b.propagate_clone(
        eye.as_ref(),
        zero.as_ref(),
        zero.as_ref(),
        30,
        Some((15, j0)),
    )
    .unwrap();
    assert!(rel(&a.covariance(), &b.covariance()) > 1e-3);
}

/// A track's length in clones counts one camera's observations: a stereo track seen by both
/// cameras at 6 clones spans 6 clones (not 12), and a max track needs more than `max_clones`
/// in one camera (OpenVINS).
#[test]
fn a_stereo_track_spans_as_many_clones_as_its_best_camera_saw() {
    use crate::{Obs, clones_seen};
    let ob = |t: i64, cam: usize| Obs {
        t_ns: t,
        cam,
        uv: nalgebra::Vector2::new(1.0, 2.0),
    };
    let both: Vec<Obs> = (0..6).flat_map(|t| [ob(t, 0), ob(t, 1)]).collect();
    assert_eq!(clones_seen(&both, 2), 6);
    let mut right_longer = both.clone();
    right_longer.extend((6..9).map(|t| ob(t, 1)));
    assert_eq!(clones_seen(&right_longer, 2), 9);
    assert_eq!(clones_seen(&both[..5], 1), 5);
    assert_eq!(clones_seen(&[], 2), 0);
}
