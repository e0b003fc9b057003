//! Recursive Householder panel QR shared by the filter's staircase QR ([`crate::filter::qr`]) and
//! the smoother's flat-QR marginalization ([`crate::marg`]).
//!
//! [`panel_qr`] factors a tall panel in faer's block-reflector convention (Elmroth–Gustavson
//! column recursion, vectorized leaves of [`LEAF`] columns). With a per-column norm threshold it
//! stops at the first column whose remaining norm is at or below it (rank revealing, pivot-free:
//! the caller drops that column and restarts on the same row, seed 001 Fig. 3 right).

use crate::SqrtScalar;
use crate::util::{abs, hypot, norm2, one, sqrt, zero};
use faer::dyn_stack::MemStack;
use faer::linalg::householder::{
    apply_block_householder_transpose_on_the_left_in_place_with_conj, make_householder_in_place,
    upgrade_householder_factor,
};
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::traits::SimdArch;
use faer::traits::pulp::{Simd, WithSimd};
use faer::{Accum, ColMut, ColRef, Conj, MatMut, Par};

/// Widest panel factored column by column inside [`panel_qr`].
const LEAF: usize = 8;

/// Householder QR of a tall panel `p` (l × b, l ≥ b) in faer's block-reflector convention: on
/// return `p` holds `R` on and above the diagonal and the essential parts of the reflectors `V`
/// below it, and `h` (b × b, upper) the factor with `Q = I − V h⁻¹ Vᵀ` (diagonal: the `τ`s,
/// strictly upper: `triu(VᵀV)`), ready for faer's block-reflector application. Recursive on the
/// columns (Elmroth–Gustavson): the left half's reflectors reach the right half as one block
/// product, so only leaves of at most [`LEAF`] columns run vector code.
///
/// `stop`: per-column thresholds (length b). Returns the number `k` of reflectors made: with
/// `stop = None` always `b`; otherwise the factorization stops at the first column `k` whose
/// remaining norm `‖p[k.., k]‖` is `≤ stop[k]` (or zero). Then only `p[.., ..k]` and
/// `h[..k, ..k]` are factor data, and every column `≥ k` holds exactly `Q_kᵀ` times its input
/// (`Q_k` the first `k` reflectors), so column `k`'s entries from row `k` on are its remainder.
pub(crate) fn panel_qr<S: SqrtScalar>(
    mut p: MatMut<'_, S>,
    mut h: MatMut<'_, S>,
    stop: Option<&[S]>,
    par: Par,
    stack: &mut MemStack,
) -> usize {
    let (l, b) = p.shape();
    debug_assert!(l >= b && h.nrows() == b && h.ncols() == b);
    debug_assert!(stop.is_none_or(|t| t.len() == b));
    if b <= LEAF {
        return leaf_qr(p, h, stop, par);
    }
    let b1 = b / 2;
    let b2 = b - b1;
    let k1 = {
        let (mut left, right) = p.rb_mut().split_at_col_mut(b1);
        let mut h11 = h.rb_mut().submatrix_mut(0, 0, b1, b1);
        let k1 = panel_qr(
            left.rb_mut(),
            h11.rb_mut(),
            stop.map(|t| &t[..b1]),
            par,
            stack,
        );
        if k1 > 0 {
            apply_block_householder_transpose_on_the_left_in_place_with_conj(
                left.rb().subcols(0, k1),
                h11.rb().submatrix(0, 0, k1, k1),
                Conj::Yes,
                right,
                par,
                stack,
            );
        }
        k1
    };
    if k1 < b1 {
        return k1;
    }
    let k2 = panel_qr(
        p.rb_mut().submatrix_mut(b1, b1, l - b1, b2),
        h.rb_mut().submatrix_mut(b1, b1, b2, b2),
        stop.map(|t| &t[b1..]),
        par,
        stack,
    );
    if k2 == 0 {
        return b1;
    }
    // h₁₂ = V₁ᵀ V₂ over the rows of V₂ (V₂ unit lower in its top k₂ rows)
    let v1 = p.rb().submatrix(b1, 0, l - b1, b1);
    let v2 = p.rb().submatrix(b1, b1, l - b1, k2);
    let mut h12 = h.rb_mut().submatrix_mut(0, b1, b1, k2);
    tri_matmul(
        h12.rb_mut(),
        BlockStructure::Rectangular,
        Accum::Replace,
        v1.subrows(0, k2).transpose(),
        BlockStructure::Rectangular,
        v2.subrows(0, k2),
        BlockStructure::UnitTriangularLower,
        one::<S>(),
        par,
    );
    if l - b1 > k2 {
        matmul(
            h12,
            Accum::Add,
            v1.subrows(k2, l - b1 - k2).transpose(),
            v2.subrows(k2, l - b1 - k2),
            one::<S>(),
            par,
        );
    }
    b1 + k2
}

/// Column-by-column Householder QR of a narrow panel (≤ [`LEAF`] columns), same output and stop
/// rule as [`panel_qr`]; each reflector reaches the remaining columns as a dot product and an axpy
/// on contiguous columns (column-major `p`), falling back to strided access otherwise.
fn leaf_qr<S: SqrtScalar>(
    p: MatMut<'_, S>,
    h: MatMut<'_, S>,
    stop: Option<&[S]>,
    par: Par,
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features enabled on `leaf_qr_avx2`.
        return unsafe { leaf_qr_avx2(p, h, stop, par) };
    }
    leaf_qr_generic(p, h, stop, par)
}

/// [`leaf_qr_generic`] compiled with AVX2 (the reflector scaling and strided fallbacks vectorize;
/// the dot and reflector kernels dispatch on their own).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn leaf_qr_avx2<S: SqrtScalar>(
    p: MatMut<'_, S>,
    h: MatMut<'_, S>,
    stop: Option<&[S]>,
    par: Par,
) -> usize {
    leaf_qr_generic(p, h, stop, par)
}

#[inline(always)]
fn leaf_qr_generic<S: SqrtScalar>(
    mut p: MatMut<'_, S>,
    mut h: MatMut<'_, S>,
    stop: Option<&[S]>,
    par: Par,
) -> usize {
    let b = p.ncols();
    let mut k = b;
    for j in 0..b {
        let (mut top, mut bot) = p.rb_mut().split_at_row_mut(j + 1);
        let Some(tau) = householder(
            &mut top[(j, j)],
            bot.rb_mut().col_mut(j),
            stop.map(|t| t[j]),
        ) else {
            k = j;
            break;
        };
        h[(j, j)] = tau;
        let tau_inv = one::<S>() / tau;
        if tau_inv == zero::<S>() || j + 1 == b {
            continue;
        }
        let (vl, mut rest) = bot.split_at_col_mut(j + 1);
        let v = vl.rb().col(j);
        // column-major: the remaining columns from row j on, as one slice for the SIMD kernel
        let block = p_cols_from(top.rb_mut(), rest.rb_mut(), j);
        if let (Some((slice, cs)), Some(vs)) = (block, v.try_as_col_major()) {
            reflect_cols(slice, cs, b - j - 1, vs.as_slice(), tau);
            continue;
        }
        for c in 0..b - j - 1 {
            let head = &mut top[(j, j + 1 + c)];
            let col = rest.rb_mut().col_mut(c);
            reflect(head, col, v, tau_inv);
        }
    }
    if k > 0 {
        upgrade_householder_factor(h.submatrix_mut(0, 0, k, k), p.rb().subcols(0, k), k, 1, par);
    }
    k
}

/// The columns `j + 1..` of the panel from row `j` on as one column-major slice `(slice, column
/// stride)`, when `top` (rows `..=j`) and `rest` (rows `j + 1..`, columns `j + 1..`) are
/// the two halves of a unit-row-stride view; `None` otherwise.
#[inline(always)]
fn p_cols_from<'a, S: SqrtScalar>(
    top: MatMut<'a, S>,
    rest: MatMut<'a, S>,
    j: usize,
) -> Option<(&'a mut [S], usize)> {
    let nc = rest.ncols();
    let m = rest.nrows() + 1;
    if nc == 0 || top.row_stride() != 1 || rest.row_stride() != 1 || rest.col_stride() < 0 {
        return None;
    }
    let cs = rest.col_stride() as usize;
    if cs < m {
        return None;
    }
    let start = top.submatrix_mut(j, j + 1, 1, nc).as_ptr_mut();
    // SAFETY: `top` and `rest` are the row halves of one unit-row-stride view, so entry (j, j + 1)
    // of `top` is directly followed in memory by column 0 of `rest` and the `nc` columns
    // (stride `cs ≥ m`) of `m` scalars each lie within `(nc − 1)·cs + m` scalars from `start`;
    // both halves are borrowed mutably for `'a`, and column `j` (the reflector) lies before
    // `start`.
    unsafe {
        if rest.rb().col(0).as_ptr() != start.add(1) {
            return None;
        }
        Some((
            core::slice::from_raw_parts_mut(start, (nc - 1) * cs + m),
            cs,
        ))
    }
}

/// faer's `make_householder_in_place` (same reflector, sign and `τ` convention: `I − v vᵀ/τ`
/// maps `[head; tail]` to `β e₀`, `β` stored in `head`, `v = [1; tail]` stored in `tail`, `τ`
/// returned), with the tail norm as a plain vectorized sum of squares when that is safe from
/// overflow and underflow; otherwise faer's scaled norm. With `min_norm = Some(t)`, a column whose
/// norm `‖[head; tail]‖` is `≤ t` (or zero) is left untouched and `None` returned.
#[inline(always)]
fn householder<S: SqrtScalar>(
    head: &mut S,
    mut tail: ColMut<'_, S>,
    min_norm: Option<S>,
) -> Option<S> {
    let dependent = |norm: S| min_norm.is_some_and(|t| !(norm > t && norm > zero()));
    let Some(t) = tail.rb_mut().try_as_col_major_mut() else {
        if min_norm.is_some() {
            let mut s = zero::<S>();
            for i in 0..tail.nrows() {
                s = hypot(s, tail[i]);
            }
            if dependent(hypot(*head, s)) {
                return None;
            }
        }
        return Some(make_householder_in_place(head, tail).tau);
    };
    let t = t.as_slice_mut();
    let ss = dot(t, t);
    // 1e-30 is far above the f32/f64 underflow range; ss finite rules out overflow
    if !(ss.finite() && ss > S::c(1e-30)) {
        if min_norm.is_some() && dependent(hypot(*head, norm2(t))) {
            return None;
        }
        return Some(make_householder_in_place(head, tail).tau);
    }
    let tail_norm = sqrt(ss);
    let h0 = *head;
    let head_norm = abs(h0);
    let norm = sqrt(head_norm * head_norm + ss);
    if dependent(norm) {
        return None;
    }
    let signed_norm = if h0 < zero::<S>() { -norm } else { norm };
    let inv = one::<S>() / (h0 + signed_norm);
    for x in t.iter_mut() {
        *x *= inv;
    }
    *head = -signed_norm;
    let q = tail_norm * abs(inv);
    Some(S::c(0.5) * (one::<S>() + q * q))
}

/// Euclidean norm of a slice: a vectorized sum of squares when that is safe from overflow and
/// underflow, the scaled [`norm2`] otherwise.
pub(crate) fn norm<S: SqrtScalar>(x: &[S]) -> S {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features enabled on `norm_avx2`.
        return unsafe { norm_avx2(x) };
    }
    norm_generic(x)
}

/// [`norm_generic`] compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn norm_avx2<S: SqrtScalar>(x: &[S]) -> S {
    norm_generic(x)
}

#[inline(always)]
fn norm_generic<S: SqrtScalar>(x: &[S]) -> S {
    let ss = dot(x, x);
    // same safety margin as in [`householder`]
    if ss.finite() && ss > S::c(1e-30) {
        sqrt(ss)
    } else {
        norm2(x)
    }
}

/// Applies `I − v vᵀ/τ` (`v = [1; ess]`, `m = ess.len() + 1` rows) from the left to
/// `ncols < LEAF` columns of a column-major slice (column `c` is `a[c·cs..c·cs + m]`): one pass
/// for all the dot products and one for all the updates, each `ess` vector loaded once for all
/// columns (the leaf is bound by loads, not FMAs).
fn reflect_cols<S: SqrtScalar>(a: &mut [S], cs: usize, ncols: usize, ess: &[S], tau: S) {
    let m = ess.len() + 1;
    assert!(ncols < LEAF && cs >= m && (ncols == 0 || a.len() >= (ncols - 1) * cs + m));
    let arch = S::Arch::default();
    match ncols {
        0 => {}
        1 => arch.dispatch(ReflectCols::<S, 1> { a, cs, ess, tau }),
        2 => arch.dispatch(ReflectCols::<S, 2> { a, cs, ess, tau }),
        3 => arch.dispatch(ReflectCols::<S, 3> { a, cs, ess, tau }),
        4 => arch.dispatch(ReflectCols::<S, 4> { a, cs, ess, tau }),
        5 => arch.dispatch(ReflectCols::<S, 5> { a, cs, ess, tau }),
        6 => arch.dispatch(ReflectCols::<S, 6> { a, cs, ess, tau }),
        _ => arch.dispatch(ReflectCols::<S, 7> { a, cs, ess, tau }),
    }
}

struct ReflectCols<'a, T, const N: usize> {
    a: &'a mut [T],
    cs: usize,
    ess: &'a [T],
    tau: T,
}

impl<T: SqrtScalar, const N: usize> WithSimd for ReflectCols<'_, T, N> {
    type Output = ();
    #[inline(always)]
    fn with_simd<V: Simd>(self, simd: V) {
        let Self { a, cs, ess, tau } = self;
        let ctx = T::simd_ctx(simd);
        let l = core::mem::size_of::<T::SimdVec<V>>() / core::mem::size_of::<T>();
        let n = ess.len();
        let nv = n / l;
        let pe = ess.as_ptr();
        let pa = a.as_mut_ptr();
        // SAFETY (all pointer accesses below): `reflect_cols` checked a.len() ≥ (N − 1)·cs + m
        // with m = n + 1, so entries c·cs..c·cs + m (c < N) are in bounds, and vector q < nv
        // covers tail entries q·l..(q + 1)·l ≤ n; SimdVec is Pod with the alignment of T, so
        // unaligned reads and writes of it are sound; `ess` does not overlap `a`.
        unsafe {
            let ld = |p: *const T| core::ptr::read_unaligned(p as *const T::SimdVec<V>);
            let z = T::simd_splat(&ctx, &T::zero_impl());
            let mut acc = [z; N];
            for q in 0..nv {
                let e = ld(pe.add(q * l));
                for (c, s) in acc.iter_mut().enumerate() {
                    *s = T::simd_mul_add(&ctx, e, ld(pa.add(c * cs + 1 + q * l)), *s);
                }
            }
            let mut k = [zero::<T>(); N];
            for (c, kc) in k.iter_mut().enumerate() {
                let col = pa.add(c * cs);
                let mut d = T::simd_reduce_sum(&ctx, acc[c]);
                for i in nv * l..n {
                    d += *pe.add(i) * *col.add(1 + i);
                }
                d += *col;
                *kc = -d / tau;
                *col += *kc;
            }
            let kv = k.map(|x| T::simd_splat(&ctx, &x));
            for q in 0..nv {
                let e = ld(pe.add(q * l));
                for (c, kc) in kv.iter().enumerate() {
                    let p = pa.add(c * cs + 1 + q * l);
                    let y = T::simd_mul_add(&ctx, *kc, e, ld(p));
                    core::ptr::write_unaligned(p as *mut T::SimdVec<V>, y);
                }
            }
            for (c, &kc) in k.iter().enumerate() {
                let col = pa.add(c * cs + 1);
                for i in nv * l..n {
                    *col.add(i) += kc * *pe.add(i);
                }
            }
        }
    }
}

/// Applies `I − v vᵀ/τ` (`v = [1; tail]`) to the column `[head; col]`.
#[inline(always)]
fn reflect<S: SqrtScalar>(head: &mut S, mut col: ColMut<'_, S>, v: ColRef<'_, S>, tau_inv: S) {
    match (col.rb_mut().try_as_col_major_mut(), v.try_as_col_major()) {
        (Some(c), Some(v)) => {
            let c = c.as_slice_mut();
            let v = v.as_slice();
            let k = -(*head + dot(v, c)) * tau_inv;
            *head += k;
            for (ci, &vi) in c.iter_mut().zip(v) {
                *ci += k * vi;
            }
        }
        _ => {
            let mut d = *head;
            for i in 0..v.nrows() {
                d += v[i] * col[i];
            }
            let k = -d * tau_inv;
            *head += k;
            for i in 0..v.nrows() {
                col[i] += k * v[i];
            }
        }
    }
}

/// Dot product, SIMD with run-time ISA dispatch (pulp through faer-traits) and four independent
/// FMA accumulators.
#[inline(always)]
fn dot<S: SqrtScalar>(a: &[S], b: &[S]) -> S {
    debug_assert_eq!(a.len(), b.len());
    S::Arch::default().dispatch(Dot { a, b })
}

struct Dot<'a, T> {
    a: &'a [T],
    b: &'a [T],
}

impl<T: SqrtScalar> WithSimd for Dot<'_, T> {
    type Output = T;
    #[inline(always)]
    fn with_simd<V: Simd>(self, simd: V) -> T {
        let Self { a, b } = self;
        let ctx = T::simd_ctx(simd);
        let l = core::mem::size_of::<T::SimdVec<V>>() / core::mem::size_of::<T>();
        let n = a.len().min(b.len());
        let nv = n / l;
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        // SAFETY (both closures and the loads below): vector q covers scalars q·l..(q + 1)·l,
        // within `n` for q < nv; SimdVec is Pod with the alignment of T, so an unaligned read
        // of it is sound.
        let ld = |p: *const T, q: usize| unsafe {
            core::ptr::read_unaligned(p.add(q * l) as *const T::SimdVec<V>)
        };
        let z = T::simd_splat(&ctx, &T::zero_impl());
        let (mut s0, mut s1, mut s2, mut s3) = (z, z, z, z);
        let mut q = 0;
        while q + 4 <= nv {
            s0 = T::simd_mul_add(&ctx, ld(pa, q), ld(pb, q), s0);
            s1 = T::simd_mul_add(&ctx, ld(pa, q + 1), ld(pb, q + 1), s1);
            s2 = T::simd_mul_add(&ctx, ld(pa, q + 2), ld(pb, q + 2), s2);
            s3 = T::simd_mul_add(&ctx, ld(pa, q + 3), ld(pb, q + 3), s3);
            q += 4;
        }
        while q < nv {
            s0 = T::simd_mul_add(&ctx, ld(pa, q), ld(pb, q), s0);
            q += 1;
        }
        let s = T::simd_add(&ctx, T::simd_add(&ctx, s0, s1), T::simd_add(&ctx, s2, s3));
        let mut d = T::simd_reduce_sum(&ctx, s);
        for i in nv * l..n {
            d += a[i] * b[i];
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use faer::dyn_stack::{MemBuffer, StackReq};
    use faer::linalg::qr::no_pivoting::factor::{qr_in_place, qr_in_place_scratch};

    /// `panel_qr` reproduces faer's blocked QR (R, reflectors and block factor) on a tall panel
    /// with a column whose tail is already zero (τ = ∞ path) and on a strided (row-major) view.
    fn check<S: SqrtScalar>(tol: f64) {
        let (l, b) = (203, 32);
        let a0 = Mat::<S>::from_fn(l, b, |i, j| {
            if j == 0 && i > 0 {
                zero()
            } else {
                S::c(
                    (((i * 37 + j * 101) % 19) as f64 - 9.0) * 0.1 + if i == j { 2.0 } else { 0.0 },
                )
            }
        });
        let mut ref_a = a0.clone();
        let mut ref_h = Mat::<S>::zeros(b, b);
        let mut buf = MemBuffer::new(StackReq::any_of(&[
            qr_in_place_scratch::<S>(l, b, b, Par::Seq, Default::default()),
            crate::filter::qr::staircase_qr_scratch::<S>(l, b, Par::Seq),
        ]));
        qr_in_place(
            ref_a.as_mut(),
            ref_h.as_mut(),
            Par::Seq,
            MemStack::new(&mut buf),
            Default::default(),
        );
        let mut row_major = Mat::<S>::zeros(b, l);
        row_major.as_mut().transpose_mut().copy_from(&a0);
        let mut col_major = a0.clone();
        for p in [col_major.as_mut(), row_major.as_mut().transpose_mut()] {
            let mut h = Mat::<S>::zeros(b, b);
            let mut p = p;
            let k = panel_qr(
                p.rb_mut(),
                h.as_mut(),
                None,
                Par::Seq,
                MemStack::new(&mut buf),
            );
            assert_eq!(k, b);
            let scale = 1.0 + ref_a.norm_max().f64();
            for j in 0..b {
                for i in 0..l {
                    let e = (p[(i, j)].f64() - ref_a[(i, j)].f64()).abs();
                    assert!(e < tol * scale, "{} a[{i},{j}] {e:e}", S::NAME);
                }
                for i in 0..=j {
                    let (x, y) = (h[(i, j)].f64(), ref_h[(i, j)].f64());
                    let ok = if y.is_infinite() {
                        x == y
                    } else {
                        (x - y).abs() < tol * (1.0 + y.abs()) * 1e2
                    };
                    assert!(ok, "{} h[{i},{j}] {x:e} vs {y:e}", S::NAME);
                }
            }
            assert!(h[(0, 0)].f64().is_infinite(), "zero tail must give τ = ∞");
        }
    }

    #[test]
    fn panel_qr_matches_faer_f64() {
        check::<f64>(1e-12);
    }

    #[test]
    fn panel_qr_matches_faer_f32() {
        check::<f32>(2e-4);
    }

    /// Deterministic test values in [-1, 1).
    fn vals<T: SqrtScalar>(n: usize, seed: usize) -> Vec<T> {
        (0..n)
            .map(|i| T::c((((i * 7919 + seed * 104729) % 2003) as f64) / 1001.5 - 1.0))
            .collect()
    }

    /// `Dot` and `ReflectCols` (1–7 columns) on one SIMD path against an f64 scalar reference,
    /// for every length 0..=67: the 4-accumulator unroll and every tail of 2-, 4-, 8- and
    /// 16-lane vectors. Returns the worst error relative to `Σ|a·b|`, in units of T's ε.
    fn kernels_on<T: SqrtScalar, V: Simd>(simd: V) -> f64 {
        let eps = T::EPSILON.f64();
        let mut worst = 0.0f64;
        for n in 0..=67 {
            let (a, b) = (vals::<T>(n, 1), vals::<T>(n, 2));
            let d = Dot { a: &a, b: &b }.with_simd(simd).f64();
            let want: f64 = a.iter().zip(&b).map(|(x, y)| x.f64() * y.f64()).sum();
            let scale: f64 = 1.0
                + a.iter()
                    .zip(&b)
                    .map(|(x, y)| (x.f64() * y.f64()).abs())
                    .sum::<f64>();
            worst = worst.max((d - want).abs() / scale / eps);
            // reflector I − v vᵀ/τ, v = [1; ess], on N columns of a column-major slice with
            // column stride cs = m + 3 (the padding must stay untouched)
            let (m, tau) = (n + 1, T::c(1.7));
            let cs = m + 3;
            macro_rules! cols {
                ($($nc:literal),*) => {$({
                    let mut a = vals::<T>(($nc - 1) * cs + m + 3, 3);
                    let orig = a.clone();
                    let ess = vals::<T>(n, 4);
                    ReflectCols::<T, $nc> { a: &mut a, cs, ess: &ess, tau }.with_simd(simd);
                    for c in 0..$nc {
                        let col = &orig[c * cs..c * cs + m];
                        let v: Vec<f64> =
                            std::iter::once(1.0).chain(ess.iter().map(|e| e.f64())).collect();
                        let vx: f64 = v.iter().zip(col).map(|(x, y)| x * y.f64()).sum();
                        let k = vx / tau.f64();
                        let scale = 1.0 + v.iter().zip(col).map(|(x, y)| (x * y.f64()).abs()).sum::<f64>();
                        for i in 0..m {
                            let want = col[i].f64() - k * v[i];
                            let e = (a[c * cs + i].f64() - want).abs() / scale / eps;
                            worst = worst.max(e);
                        }
                        for i in m..cs.min(a.len() - c * cs) {
                            assert_eq!(a[c * cs + i], orig[c * cs + i], "padding written");
                        }
                    }
                })*};
            }
            cols!(1, 2, 3, 4, 5, 6, 7);
        }
        worst
    }

    fn kernels_on_every_path<T: SqrtScalar>() {
        let mut paths = vec![("scalar", kernels_on::<T, _>(pulp::Scalar::new()))];
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(s) = pulp::x86::V3::try_new() {
                paths.push(("avx2", kernels_on::<T, _>(s)));
            }
            if let Some(s) = pulp::x86::V4::try_new() {
                paths.push(("avx512", kernels_on::<T, _>(s)));
            }
        }
        for (name, worst) in paths {
            // a length-68 sum in T's precision: a few ε relative to Σ|a·b|
            assert!(worst < 8.0, "{} {name}: worst error {worst:.2} ε", T::NAME);
        }
    }

    #[test]
    fn simd_kernels_match_scalar_reference_on_every_dispatch_path_f64() {
        kernels_on_every_path::<f64>();
    }

    #[test]
    fn simd_kernels_match_scalar_reference_on_every_dispatch_path_f32() {
        kernels_on_every_path::<f32>();
    }

    /// The AVX2-compiled leaf QR and the generic one give bit-identical factors.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn leaf_qr_avx2_and_generic_are_bit_identical() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        for (l, b) in [(9, 1), (23, 5), (37, LEAF - 1), (64, LEAF)] {
            let a0 = Mat::<f64>::from_fn(l, b, |i, j| {
                vals::<f64>(1, i * 31 + j * 7 + 1)[0] + if i == j { 2.0 } else { 0.0 }
            });
            let (mut p1, mut p2) = (a0.clone(), a0.clone());
            let (mut h1, mut h2) = (Mat::<f64>::zeros(b, b), Mat::<f64>::zeros(b, b));
            let k1 = leaf_qr_generic(p1.as_mut(), h1.as_mut(), None, Par::Seq);
            // SAFETY: the features were detected above.
            let k2 = unsafe { leaf_qr_avx2(p2.as_mut(), h2.as_mut(), None, Par::Seq) };
            assert_eq!(k1, k2);
            assert!(
                p1 == p2 && h1 == h2,
                "leaf QR {l}x{b} differs between dispatch paths"
            );
        }
    }
}
