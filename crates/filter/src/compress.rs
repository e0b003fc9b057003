//! Measurement compression (Mourikis & Roumeliotis; OpenVINS's `UpdaterHelper::measurement_compress_inplace`):
//! whitened rows `(H, r)` that touch only the first `c` states are replaced by the `p ≤ c` rows
//! `(R, Qᵀr)` of the QR factorization `H = QR`. `Q` is orthogonal, so the rows keep unit noise
//! and the update (covariance and increment) is the same; the rows of `Qᵀr` past `p` have no
//! `H` and drop out. It pays when the rows outnumber the columns they touch: the MSCKF rows of
//! a stereo frame (about 850 rows over the ~100 calibration and clone columns on a rendered
//! EuRoC-like sequence) before the batched update over all `n` states (eq. 29).

use crate::cov::GrowBuf;
use faer::{Col, Mat, Par};
use sqrt::SqrtScalar;
use sqrt::filter::{staircase_qr_in_place, staircase_qr_scratch};

/// Whether compressing `m` rows over `c` columns pays before an update over `n` states: the
/// QR costs about `2 m c²` flops, the update about `3 m n²` (`A = HUᵀ`, then its QR or its
/// Gram matrix), and the copies and the narrower QR run at a lower rate, so compression is
/// asked to save at least twice its flops: `4 m c² < 3 (m − c) n²`. (At break-even, `2 m c²`, it made the
/// `udel_gore_stereo` stream 4 % slower; on rendered stereo images, about 850 MSCKF rows over
/// ~116 of ~270 states, it passes easily.)
pub(crate) fn pays(m: usize, c: usize, n: usize) -> bool {
    m > c && 4 * m * c * c < 3 * (m - c) * n * n
}

/// Compresses rows `0..m` of `(h, r)`, which are zero past column `c`, in place and returns the
/// number `p` of rows kept (rows `p..m` are left to the caller to drop): the blocked staircase
/// QR of seed 000's kernels ([`sqrt::filter::staircase_qr_in_place`]) of `[H | r]` over the
/// columns `c0..c` (`c0` the first nonzero column: the MSCKF rows do not touch the IMU state),
/// with `p = min(m, c − c0)`. `a` and `buf` are workspaces (no allocation once they are large
/// enough).
pub(crate) fn compress_rows<S: SqrtScalar>(
    h: &mut Mat<S>,
    r: &mut Col<S>,
    m: usize,
    c: usize,
    a: &mut Mat<S>,
    buf: &mut GrowBuf,
) -> usize {
    let z = S::zero();
    let c0 = (0..c)
        .find(|&j| h.col(j).subrows(0, m).iter().any(|&x| x != z))
        .unwrap_or(c);
    let k = c - c0;
    let p = m.min(k);
    if p == 0 {
        // no state touched: the rows carry no information for the update
        return 0;
    }
    a.resize_with(m, k + 1, |_, _| z);
    a.as_mut()
        .submatrix_mut(0, 0, m, k)
        .copy_from(h.as_ref().submatrix(0, c0, m, k));
    a.as_mut().col_mut(k).copy_from(r.as_ref().subrows(0, m));
    let st = buf.stack(staircase_qr_scratch::<S>(m, k + 1, Par::Seq));
    staircase_qr_in_place(a.as_mut(), p, Par::Seq, st);
    h.as_mut().submatrix_mut(0, 0, p, c).fill(z);
    h.as_mut()
        .submatrix_mut(0, c0, p, k)
        .copy_from(a.as_ref().submatrix(0, 0, p, k));
    r.as_mut()
        .subrows_mut(0, p)
        .copy_from(a.as_ref().col(k).subrows(0, p));
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::UpdateKind;
    use crate::cov::Cov;
    use crate::tests::{Lcg, rel, rel_col, tol};

    /// The compressed rows give the update of the full rows: the same `UᵀU` and `δx` (1e-9
    /// relative in f64, 1e-4 in f32), with one row per column they touch.
    fn check<S: SqrtScalar>() {
        let tol = tol::<S>();
        let (n, c, m) = (40, 24, 90);
        let mut g = Lcg(7);
        let sig: Vec<f64> = (0..n).map(|i| 0.5 + 0.01 * i as f64).collect();
        let mut a = Cov::<S>::from_sigmas(&sig, UpdateKind::Pqr);
        // correlate the states with one dense update first
        let h0 = Mat::<S>::from_fn(n, n, |_, _| S::c(0.3 * g.next()));
        let r0 = Col::<S>::from_fn(n, |_| S::c(g.next()));
        let mut dx = Col::<S>::zeros(n);
        a.update_into(h0.as_ref(), r0.as_ref(), &mut dx).unwrap();
        let mut b = a.clone();
        // rows over the columns 1..c (column 0 unused, as the IMU state by MSCKF rows)
        let mut h = Mat::<S>::from_fn(m, n, |_, j| {
            if (1..c).contains(&j) {
                S::c(g.next())
            } else {
                S::zero()
            }
        });
        let mut r = Col::<S>::from_fn(m, |_| S::c(g.next()));
        let (mut dxa, mut dxb) = (Col::<S>::zeros(n), Col::<S>::zeros(n));
        a.update_into(h.as_ref(), r.as_ref(), &mut dxa).unwrap();
        let (mut ws, mut buf) = (Mat::new(), GrowBuf::default());
        let p = compress_rows(&mut h, &mut r, m, c, &mut ws, &mut buf);
        assert_eq!(p, c - 1, "one row per column after the first nonzero one");
        // the kept rows are upper triangular over the touched columns 1..c
        for i in 0..p {
            for j in 0..n {
                if j <= i || j >= c {
                    assert!(h[(i, j)] == S::zero(), "row {i} col {j}: {:?}", h[(i, j)]);
                }
            }
        }
        let hc = h.as_ref().subrows(0, p);
        let rc = r.as_ref().subrows(0, p);
        b.update_into(hc, rc, &mut dxb).unwrap();
        let e = rel(&b.covariance(), &a.covariance());
        assert!(e < tol, "P differs: {e}");
        let e = rel_col(&dxb, &Col::from_fn(n, |i| dxa[i].f64()));
        assert!(e < tol, "δx differs: {e}");
    }

    #[test]
    fn compressed_rows_give_the_same_update_f64() {
        check::<f64>();
    }

    #[test]
    fn compressed_rows_give_the_same_update_f32() {
        check::<f32>();
    }

    #[test]
    fn compression_pays_only_with_many_rows() {
        assert!(!pays(100, 100, 260));
        assert!(!pays(50, 100, 260));
        assert!(pays(850, 100, 260));
        // few rows over almost every state: the QR costs more than it saves
        assert!(!pays(300, 250, 260));
    }
}
