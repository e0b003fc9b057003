//! QR propagation (seed 000 eq. 8), propagation with stochastic cloning (eq. 18) and state
//! marginalization by column removal (eq. 19).
//!
//! The state transition acts on the leading `ni` (IMU) states only: `Φ = blockdiag(Φ_I, I)`, as in
//! sqrtVINS. Where the QR is skipped, precisely:
//! - [`propagate_stack`] does no QR at all: the IMU columns become `[W½; U_II Φ_Iᵀ; 0]` (only the
//!   leading `ni × ni` block of `U` is multiplied), every other column of `U` is copied one block of
//!   `ni` rows lower, the clone columns are copies. The result is a tall staircase of bandwidth `ni`
//!   (Algorithm 1 "skip QR").
//! - [`marginalize_in_place`] removes columns and re-triangularizes with one staircase QR; panels
//!   left of the first removed column of a square `U` are already triangular and skipped, so
//!   removing trailing columns (SLAM features, the oldest clone when no feature follows) costs no QR.
//! - [`propagate_clone_marginalize`] = stack + one QR that both triangularizes the propagation and
//!   removes the marginalized states (sqrtVINS: QR once per frame, in the marginalization).

use super::qr::{staircase_qr_in_place, staircase_qr_scratch};
use super::zero;
use crate::SqrtScalar;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::{Accum, Mat, MatRef, Par};
use std::ops::Range;

/// Which IMU columns a stochastic clone copies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloneSource {
    /// The propagated IMU state x_{k+1} (OpenVINS / sqrtVINS: clone at the image time).
    Propagated,
    /// The IMU state x_k before propagation (seed 000 eq. 18 as printed).
    Previous,
}

/// A stochastic clone: copies of the IMU columns `src` inserted as new state columns at `at`
/// (an index of the propagated, cloned state; `at ≥ ni`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CloneSpec {
    pub src: Range<usize>,
    pub at: usize,
    pub source: CloneSource,
}

/// The propagation(-with-cloning) stack of seed 000 eqs. 8 / 18 without QR: for `U` (n × n upper),
/// `Φ_I` (ni × ni) and `W½` (ni × ni upper, `W = W½ᵀW½`) returns the (n + ni) × (n + nc) matrix
/// `A` with `AᵀA` = the propagated (and cloned) covariance.
pub fn propagate_stack<S: SqrtScalar>(
    u: MatRef<'_, S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    clone: Option<&CloneSpec>,
) -> Mat<S> {
    let mut a = Mat::new();
    propagate_stack_into(&mut a, u, phi, w_half, clone);
    a
}

/// [`propagate_stack`] into `a`, resized (no allocation once its capacity suffices).
pub fn propagate_stack_into<S: SqrtScalar>(
    a: &mut Mat<S>,
    u: MatRef<'_, S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    clone: Option<&CloneSpec>,
) {
    let n = u.nrows();
    let ni = phi.nrows();
    assert!(u.ncols() == n && phi.ncols() == ni && w_half.shape() == (ni, ni) && ni <= n);
    let (nc, at) = match clone {
        Some(c) => {
            assert!(
                c.src.end <= ni && c.at >= ni && c.at <= n,
                "bad clone spec {c:?}"
            );
            (c.src.len(), c.at)
        }
        None => (0, n),
    };
    a.resize_with(n + ni, n + nc, |_, _| zero::<S>());
    a.fill(zero::<S>());
    // IMU columns: [W½; U_II Φᵀ; 0]
    for j in 0..ni {
        for i in 0..=j {
            a[(i, j)] = w_half[(i, j)];
        }
    }
    tri_matmul(
        a.as_mut().submatrix_mut(ni, 0, ni, ni),
        BlockStructure::Rectangular,
        Accum::Replace,
        u.submatrix(0, 0, ni, ni),
        BlockStructure::TriangularUpper,
        phi.transpose(),
        BlockStructure::Rectangular,
        S::c(1.0),
        Par::Seq,
    );
    // other columns shifted down by ni rows (and right by nc after the clone slot)
    for j in ni..n {
        let jn = if j < at { j } else { j + nc };
        a.as_mut()
            .col_mut(jn)
            .subrows_mut(ni, j + 1)
            .copy_from(u.col(j).subrows(0, j + 1));
    }
    if let Some(c) = clone {
        for (k, s) in c.src.clone().enumerate() {
            match c.source {
                CloneSource::Propagated => {
                    for i in 0..2 * ni {
                        a[(i, at + k)] = a[(i, s)];
                    }
                }
                CloneSource::Previous => {
                    for i in 0..=s {
                        a[(ni + i, at + k)] = u[(i, s)];
                    }
                }
            }
        }
    }
}

/// Workspace of [`marginalize_in_place`] for an `nrows × ncols` input.
pub fn marginalize_scratch<S: SqrtScalar>(nrows: usize, ncols: usize, par: Par) -> StackReq {
    staircase_qr_scratch::<S>(nrows, ncols, par)
}

/// Seed 000 eq. 19: removes the columns `drop` (sorted, unique) of the square-root factor `a`
/// (square upper `U`, or the tall staircase of [`propagate_stack`]), re-triangularizes with one
/// staircase QR (skipping what is already triangular) and crops `a` to the square upper `U_R`.
pub fn marginalize_in_place<S: SqrtScalar>(
    a: &mut Mat<S>,
    drop: &[usize],
    par: Par,
    stack: &mut MemStack,
) {
    let (r, c) = a.shape();
    assert!(
        drop.windows(2).all(|w| w[0] < w[1]) && drop.last().is_none_or(|&d| d < c),
        "marginalize: drop indices must be sorted, unique and < {c}"
    );
    let keep = c - drop.len();
    assert!(r >= keep, "marginalize: {r} rows < {keep} kept columns");
    let mut dst = 0;
    let mut di = 0;
    for j in 0..c {
        if di < drop.len() && drop[di] == j {
            di += 1;
            continue;
        }
        if dst != j {
            // dst < j: copy column j into column dst
            let (left, right) = a.as_mut().split_at_col_mut(j);
            left.col_mut(dst).copy_from(right.col(0));
        }
        dst += 1;
    }
    staircase_qr_in_place(a.as_mut().subcols_mut(0, keep), keep, par, stack);
    a.truncate(keep, keep);
    // rows below `keep` are dropped by the truncation; the staircase QR zeroed the strict lower part
    debug_assert!((0..keep).all(|j| (j + 1..keep).all(|i| a[(i, j)] == zero::<S>())));
}

/// Seed 000 eq. 8 (and eq. 18 with `clone`): the propagated upper-triangular square root, by the
/// stack of [`propagate_stack`] and one staircase QR.
pub fn propagate_qr<S: SqrtScalar>(
    u: MatRef<'_, S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    clone: Option<&CloneSpec>,
) -> Mat<S> {
    propagate_clone_marginalize(u, phi, w_half, clone, &[])
}

/// Workspace of [`propagate_in_place`] for `n` states, `ni` IMU states and `nc` cloned ones.
pub fn propagate_scratch<S: SqrtScalar>(n: usize, ni: usize, nc: usize, par: Par) -> StackReq {
    marginalize_scratch::<S>(n + ni, n + nc, par)
}

/// Seed 000 eq. 18 in place: the propagation(-with-cloning) stack goes into `spare`, is
/// triangularized by one staircase QR and swapped with `u`, so neither allocates once their
/// capacities suffice (the filter reserves them for its largest state). `couple = (c, j)` adds
/// `j·δx[c]` to the clone (the time offset: the clone is the pose at `t_cam + t_d`).
#[allow(clippy::too_many_arguments)]
pub fn propagate_in_place<S: SqrtScalar>(
    u: &mut Mat<S>,
    spare: &mut Mat<S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    clone: Option<&CloneSpec>,
    couple: Option<(usize, &[S])>,
    par: Par,
    stack: &mut MemStack,
) {
    propagate_stack_into(spare, u.as_ref(), phi, w_half, clone);
    if let (Some(cs), Some((c, j))) = (clone, couple) {
        assert!(
            c < cs.at && j.len() == cs.src.len(),
            "coupling column {c} after the clone"
        );
        for (k, &jk) in j.iter().enumerate() {
            for i in 0..spare.nrows() {
                let v = spare[(i, c)];
                spare[(i, cs.at + k)] += jk * v;
            }
        }
    }
    marginalize_in_place(spare, &[], par, stack);
    std::mem::swap(u, spare);
}

/// Algorithm 1 of seed 000: propagation with cloning (QR skipped) followed by the marginalization
/// of the states `drop` (indices of the cloned state) in a single staircase QR.
pub fn propagate_clone_marginalize<S: SqrtScalar>(
    u: MatRef<'_, S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    clone: Option<&CloneSpec>,
    drop: &[usize],
) -> Mat<S> {
    let mut a = propagate_stack(u, phi, w_half, clone);
    let (r, c) = a.shape();
    let mut buf = MemBuffer::new(marginalize_scratch::<S>(r, c, Par::Seq));
    marginalize_in_place(&mut a, drop, Par::Seq, MemStack::new(&mut buf));
    a
}
