//! Schur-complement baselines (seed 001 §3.2.2) next to the square-root kernels.
//!
//! - The per-landmark Schur complement (Basalt's `ABS_SC`, `--opt sc`) is
//!   [`crate::linearization::SchurBlock`], behind the same seam as the nullspace block.
//! - [`hessian_from_stacked`], [`schur_marginalize`]: marginalization on the Hessian with the
//!   Moore–Penrose pseudo-inverse of `H_μμ` from its eigen decomposition (eqs. 22–23).
//! - [`ldlt_sqrt`]: pivoted LDLT square root `J = √D·Lᵀ·P` of a PSD Hessian (Basalt's `SqToSqrt`).
//! - [`HessianPrior`]: Hessian-only prior storage `(H_m, b_m)` (eq. 3) with its shift (eq. 6).

use crate::SqrtScalar;
use crate::marg::SqrtPrior;
use crate::util::{abs, normal_equations_into, sqrt, zero};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::mat::AsMatMut;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// `H = JᵀJ` (full symmetric) and `b = Jᵀr` of a stacked `a = [J | r]`.
pub fn hessian_from_stacked<S: SqrtScalar>(
    a: MatRef<'_, S>,
    mut h: MatMut<'_, S>,
    b: MatMut<'_, S>,
    par: Par,
) {
    let n = a.ncols() - 1;
    let j = a.get(.., ..n);
    normal_equations_into(h.rb_mut(), b, j, a.get(.., n..), par);
    for c in 0..n {
        for i in 0..c {
            h[(i, c)] = h[(c, i)];
        }
    }
}

/// Scratch of [`schur_marginalize`] for `n` columns of which `n_marg` are marginalized.
pub fn schur_marginalize_scratch<S: SqrtScalar>(n: usize, n_marg: usize) -> StackReq {
    let nk = n - n_marg;
    StackReq::all_of(&[
        faer::linalg::temp_mat_scratch::<S>(n_marg, n_marg),
        faer::linalg::temp_mat_scratch::<S>(n_marg, 1),
        faer::linalg::temp_mat_scratch::<S>(n_marg, nk + 1),
        faer::linalg::evd::self_adjoint_evd_scratch::<S>(
            n_marg,
            faer::linalg::evd::ComputeEigenvectors::Yes,
            Par::Seq,
            Default::default(),
        ),
    ])
}

/// Pseudo-Schur complement (seed 001 eqs. 22–23) of the augmented `hb = [H | b]` (n × n+1,
/// `H` full symmetric) over its first `n_marg` columns, written to `out = [H̃ | b̃]`
/// (n_κ × n_κ+1): `H̃ = H_κκ − H_κμ H_μμ⁺ H_μκ`, `b̃ = b_κ − H_κμ H_μμ⁺ b_μ`. `H_μμ⁺` comes from
/// its eigen decomposition; eigenvalues ≤ `rel_tol · λ_max` count as zero. Evaluated as
/// `H̃ = H_κκ − XᵀX` with `X = D^{-½}Vᵀ H_μκ`. Returns the rank of `H_μμ`.
pub fn schur_marginalize<S: SqrtScalar>(
    hb: MatRef<'_, S>,
    n_marg: usize,
    rel_tol: f64,
    mut out: MatMut<'_, S>,
    par: Par,
    stack: &mut MemStack,
) -> usize {
    let n = hb.nrows();
    let nk = n - n_marg;
    let (mut u, stack) = faer::linalg::temp_mat_zeroed::<S, _, _>(n_marg, n_marg, stack);
    let mut u = u.as_mat_mut();
    let (mut s, stack) = faer::linalg::temp_mat_zeroed::<S, _, _>(n_marg, 1, stack);
    let mut s = s.as_mat_mut();
    let (mut x, stack) = faer::linalg::temp_mat_zeroed::<S, _, _>(n_marg, nk + 1, stack);
    let mut x = x.as_mat_mut();
    let mut rank = 0;
    if n_marg > 0 {
        let ok = faer::linalg::evd::self_adjoint_evd(
            hb.get(..n_marg, ..n_marg),
            s.rb_mut().col_mut(0).as_diagonal_mut(),
            Some(u.rb_mut()),
            Par::Seq,
            stack,
            Default::default(),
        );
        let mut smax = zero::<S>();
        for i in 0..n_marg {
            smax = if abs(s[(i, 0)]) > smax {
                abs(s[(i, 0)])
            } else {
                smax
            };
        }
        let thr = S::c(rel_tol) * smax;
        // X = D^{-½} Vᵀ [H_μκ | b_μ], rows of zero eigenvalues zeroed
        faer::linalg::matmul::matmul(
            x.rb_mut(),
            Accum::Replace,
            u.rb().transpose(),
            hb.get(..n_marg, n_marg..),
            S::c(1.0),
            par,
        );
        for i in 0..n_marg {
            let d = s[(i, 0)];
            let f = if ok.is_ok() && d > thr && d > zero() {
                rank += 1;
                S::c(1.0) / sqrt(d)
            } else {
                zero()
            };
            for c in 0..nk + 1 {
                x[(i, c)] *= f;
            }
        }
    }
    out.copy_from(hb.get(n_marg.., n_marg..));
    let xk = x.rb().get(.., ..nk);
    triangular::matmul(
        out.rb_mut().get_mut(.., ..nk),
        BlockStructure::TriangularLower,
        Accum::Add,
        xk.transpose(),
        BlockStructure::Rectangular,
        xk,
        BlockStructure::Rectangular,
        S::c(-1.0),
        par,
    );
    faer::linalg::matmul::matmul(
        out.rb_mut().get_mut(.., nk..),
        Accum::Add,
        xk.transpose(),
        x.rb().get(.., nk..),
        S::c(-1.0),
        par,
    );
    for c in 0..nk {
        for i in 0..c {
            out[(i, c)] = out[(c, i)];
        }
    }
    rank
}

/// Pivoted LDLT square root of a PSD `(h, b)` (Basalt's `SqToSqrt`, seed 001 §4.3.1 "LDLT"):
/// `P H Pᵀ = L D Lᵀ` with the largest remaining diagonal as pivot; `J = √D Lᵀ P`,
/// `r = √D⁻¹ L⁻¹ P b`. Pivots `≤ rel_tol · max diag` (or negative, as rounding makes them in
/// f32) end the factorization: the prior keeps `rank` rows.
pub fn ldlt_sqrt<S: SqrtScalar>(h: MatRef<'_, S>, b: MatRef<'_, S>, rel_tol: f64) -> SqrtPrior<S> {
    let n = h.nrows();
    let mut a = h.to_owned();
    let mut perm: Vec<usize> = (0..n).collect();
    let mut dmax = zero::<S>();
    for i in 0..n {
        if abs(a[(i, i)]) > dmax {
            dmax = abs(a[(i, i)]);
        }
    }
    let thr = S::c(rel_tol) * dmax;
    let mut rank = 0;
    for k in 0..n {
        let mut p = k;
        for i in k + 1..n {
            if a[(i, i)] > a[(p, p)] {
                p = i;
            }
        }
        if p != k {
            perm.swap(k, p);
            // symmetric swap of rows/cols k and p (full storage)
            for c in 0..n {
                let t = a[(k, c)];
                a[(k, c)] = a[(p, c)];
                a[(p, c)] = t;
            }
            for i in 0..n {
                let t = a[(i, k)];
                a[(i, k)] = a[(i, p)];
                a[(i, p)] = t;
            }
        }
        let d = a[(k, k)];
        if !d.finite() || d <= thr || d <= zero() {
            break;
        }
        rank += 1;
        for i in k + 1..n {
            a[(i, k)] /= d;
        }
        for j in k + 1..n {
            let ljd = a[(j, k)] * d;
            for i in j..n {
                let l = a[(i, k)];
                a[(i, j)] -= l * ljd;
            }
            for i in j + 1..n {
                a[(j, i)] = a[(i, j)];
            }
        }
    }
    // J[i, perm[j]] = √d_i L[j, i] (j ≥ i); r = √D⁻¹ L⁻¹ P b over the first `rank` pivots
    let mut j = Mat::<S>::zeros(rank, n);
    let mut y: Vec<S> = (0..n).map(|i| b[(perm[i], 0)]).collect();
    for i in 0..rank {
        for k in i + 1..n {
            let l = a[(k, i)];
            let yi = y[i];
            y[k] -= l * yi;
        }
    }
    let mut r = vec![zero::<S>(); rank];
    for i in 0..rank {
        let sd = sqrt(a[(i, i)]);
        j[(i, perm[i])] = sd;
        for k in i + 1..n {
            j[(i, perm[k])] = sd * a[(k, i)];
        }
        r[i] = y[i] / sd;
    }
    SqrtPrior { j, r }
}

/// A marginalization prior stored as a Hessian `E_m = ½δᵀHδ + bᵀδ` (seed 001 eq. 3).
#[derive(Clone, Debug)]
pub struct HessianPrior<S: SqrtScalar> {
    /// `n × n` symmetric.
    pub h: Mat<S>,
    /// `n × 1`.
    pub b: Mat<S>,
}

impl<S: SqrtScalar> HessianPrior<S> {
    /// Shifts the expansion point by `δ`: `b ← b + H δ` (seed 001 eq. 6).
    pub fn shift(&mut self, delta: &[S]) {
        let n = self.h.nrows();
        for (c, &d) in delta.iter().enumerate() {
            for i in 0..n {
                self.b[(i, 0)] += self.h[(i, c)] * d;
            }
        }
    }

    /// SC marginalization of a stacked `[J | r]` on the Hessian: `H = JᵀJ`, pseudo-Schur
    /// complement over the first `n_marg` columns (eigen tolerance `rel_tol`). Returns the
    /// prior and the rank of `H_μμ`. Allocates (a baseline, not a per-frame kernel).
    pub fn marginalize_stacked(
        a: MatRef<'_, S>,
        n_marg: usize,
        rel_tol: f64,
        par: Par,
    ) -> (Self, usize) {
        let n = a.ncols() - 1;
        let mut hb = Mat::<S>::zeros(n, n + 1);
        {
            let (h, b) = hb.as_mut().split_at_col_mut(n);
            hessian_from_stacked(a, h, b, par);
        }
        let nk = n - n_marg;
        let mut out = Mat::<S>::zeros(nk, nk + 1);
        let mut buf = MemBuffer::new(schur_marginalize_scratch::<S>(n, n_marg));
        let rank = schur_marginalize(
            hb.as_ref(),
            n_marg,
            rel_tol,
            out.as_mut(),
            par,
            MemStack::new(&mut buf),
        );
        let h = out.as_ref().get(.., ..nk).to_owned();
        let b = out.as_ref().get(.., nk..).to_owned();
        (Self { h, b }, rank)
    }
}
