//! Small scalar helpers for the smoother- and filter-side kernels, and the normal equations.
//!
//! `SqrtScalar` carries both nalgebra's and faer's field traits, so plain method calls such as
//! `x.sqrt()` are ambiguous; these helpers pick nalgebra's implementation explicitly.

use crate::SqrtScalar;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// `n` and half as much again: the headroom a buffer that outgrows its capacity is given, so
/// that a size peaking later than the warm-up does not reallocate on whichever frame it peaks.
pub fn with_headroom(n: usize) -> usize {
    n + n / 2
}

/// Makes room in `m` for `nrows × ncols`, re-allocating only when the capacity is exceeded,
/// and then with headroom: past its row capacity to half as many rows and columns again (so
/// a size that peaks later than the warm-up does not reallocate on whichever frame it
/// peaks), columns always to a multiple of 16.
pub fn reserve_with_headroom<S: SqrtScalar>(m: &mut Mat<S>, nrows: usize, ncols: usize) {
    // a column-major `Mat`'s column stride is its row capacity
    let row_cap = m.col_stride().unsigned_abs();
    let (rows, cols) = if nrows > row_cap {
        (with_headroom(nrows), with_headroom(ncols))
    } else {
        (row_cap, ncols)
    };
    // a no-op when the capacity suffices
    m.reserve(rows.next_multiple_of(16), cols.next_multiple_of(16));
}

/// Makes room in `v` for `n` elements, re-allocating only when its capacity is short, and
/// then for half as many again (at least `min`): the `Vec` counterpart of
/// [`reserve_with_headroom`].
pub fn reserve_vec_with_headroom<T>(v: &mut Vec<T>, n: usize, min: usize) {
    if n > v.capacity() {
        v.reserve(with_headroom(n).max(min) - v.len());
    }
}

/// Resizes `m` to `nrows × ncols` and zeroes it, re-allocating only when the capacity is
/// exceeded ([`reserve_with_headroom`]), so a window whose size varies frame to frame settles
/// on buffers it reuses.
pub fn resize_zeroed<S: SqrtScalar>(m: &mut Mat<S>, nrows: usize, ncols: usize) {
    reserve_with_headroom(m, nrows, ncols);
    m.resize_with(nrows, ncols, |_, _| zero());
    m.fill(zero());
}

/// √x.
#[inline(always)]
pub fn sqrt<S: SqrtScalar>(x: S) -> S {
    nalgebra::ComplexField::sqrt(x)
}

/// |x|.
#[inline(always)]
pub fn abs<S: SqrtScalar>(x: S) -> S {
    nalgebra::ComplexField::abs(x)
}

/// 0.
#[inline(always)]
pub fn zero<S: SqrtScalar>() -> S {
    S::c(0.0)
}

/// 1.
#[inline(always)]
pub fn one<S: SqrtScalar>() -> S {
    S::c(1.0)
}

/// √(a² + b²) without intermediate overflow.
#[inline(always)]
pub fn hypot<S: SqrtScalar>(a: S, b: S) -> S {
    nalgebra::ComplexField::hypot(a, b)
}

/// Euclidean norm of a slice (scaled to avoid overflow/underflow).
pub fn norm2<S: SqrtScalar>(x: &[S]) -> S {
    let mut scale = zero::<S>();
    for &v in x {
        let a = abs(v);
        if a > scale {
            scale = a;
        }
    }
    if scale == zero() || !scale.finite() {
        return scale;
    }
    let inv = one::<S>() / scale;
    let mut s = zero::<S>();
    for &v in x {
        let t = v * inv;
        s += t * t;
    }
    scale * sqrt(s)
}

/// Normal equations of the rows `[J | r]`: the lower triangle of `H = JᵀJ` into `h` (the strict
/// upper part is left as it was) and `b = Jᵀr` into `b`.
pub(crate) fn normal_equations_into<S: SqrtScalar>(
    h: MatMut<'_, S>,
    b: MatMut<'_, S>,
    j: MatRef<'_, S>,
    r: MatRef<'_, S>,
    par: Par,
) {
    tri_matmul(
        h,
        BlockStructure::TriangularLower,
        Accum::Replace,
        j.transpose(),
        BlockStructure::Rectangular,
        j,
        BlockStructure::Rectangular,
        S::c(1.0),
        par,
    );
    matmul(b, Accum::Replace, j.transpose(), r, S::c(1.0), par);
}
