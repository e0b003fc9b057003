//! Square-root information filter (SRIF) update: the baseline of seed 000 Table III / Fig. 4.
//!
//! `Λ = P⁻¹ = RᵀR` with `R` upper triangular. At the current estimate the prior residual is zero,
//! so a whitened measurement `(H, r)` updates by the QR of `[R 0; H r] = Q [R⁺ z; 0 e]` and
//! `δx = R⁺⁻¹ z`. Rows are ordered by first nonzero column (Γ) and factored by the staircase QR.
//! Flops: `2 m n²` (QR, triangle on top exploited) + `n²` (back-substitution).

use super::qr::{first_nonzero_per_row, staircase_qr_in_place, staircase_qr_scratch};
use super::update::{UpdateInfo, cond_diag, lead_row, staircase_row_order};
use super::{FilterError, run_with_dx, zero};
use crate::SqrtScalar;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::triangular_solve::solve_upper_triangular_in_place;
use faer::linalg::{temp_mat_scratch, temp_mat_zeroed};
use faer::mat::AsMatMut;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Col, ColMut, ColRef, Mat, MatMut, MatRef, Par};

/// Workspace of [`srif_update_in_place`].
pub fn srif_update_scratch<S: SqrtScalar>(n: usize, m: usize, par: Par) -> StackReq {
    StackReq::all_of(&[
        StackReq::new::<usize>(m),
        StackReq::new::<usize>(m),
        StackReq::new::<usize>(n + 1),
        temp_mat_scratch::<S>(n + m, n + 1),
        staircase_qr_scratch::<S>(n + m, n + 1, par),
    ])
}

/// SRIF update in place: `R ← R⁺`, `dx ← R⁺⁻¹ z`. Returns the diagonal condition estimate of `R⁺`.
pub fn srif_update_in_place<S: SqrtScalar>(
    mut rinfo: MatMut<'_, S>,
    h: MatRef<'_, S>,
    r: ColRef<'_, S>,
    mut dx: ColMut<'_, S>,
    par: Par,
    stack: &mut MemStack,
) -> Result<UpdateInfo, FilterError> {
    let (m, n) = h.shape();
    assert!(rinfo.nrows() == n && rinfo.ncols() == n && r.nrows() == m && dx.nrows() == n);
    let (mut f, stack) = stack.make_with(m, |_| 0usize);
    first_nonzero_per_row(h, &mut f);
    let (mut pos, stack) = stack.make_with(m, |_| 0usize);
    let (mut cnt, stack) = stack.make_with(n + 1, |_| 0usize);
    staircase_row_order(&f, &mut pos, &mut cnt);
    let (mut w, stack) = temp_mat_zeroed::<S, _, _>(n + m, n + 1, stack);
    let mut w = w.as_mat_mut();
    for j in 0..n {
        let row = lead_row(&cnt, j);
        for c in j..n {
            w[(row, c)] = rinfo[(j, c)];
        }
    }
    for c in 0..n {
        let src = h.col(c);
        let mut dst = w.rb_mut().col_mut(c);
        for i in 0..m {
            dst[pos[i]] = src[i];
        }
    }
    for i in 0..m {
        w[(pos[i], n)] = r[i];
    }
    staircase_qr_in_place(w.rb_mut(), n, par, stack);
    for j in 0..n {
        for i in 0..n {
            rinfo[(i, j)] = if i <= j { w[(i, j)] } else { zero::<S>() };
        }
    }
    for i in 0..n {
        dx[i] = w[(i, n)];
    }
    if !(0..n).all(|i| rinfo[(i, i)].finite() && rinfo[(i, i)] != zero::<S>()) {
        return Err(FilterError::NotFinite {
            what: "SRIF factor R",
        });
    }
    solve_upper_triangular_in_place(rinfo.rb(), dx.rb_mut().as_mat_mut(), par);
    Ok(UpdateInfo {
        touched: n,
        cond_f: cond_diag(rinfo.rb()),
    })
}

/// Allocating SRIF update: returns `δx`, updates `rinfo` in place.
pub fn srif_update<S: SqrtScalar>(
    rinfo: &mut Mat<S>,
    h: MatRef<'_, S>,
    r: ColRef<'_, S>,
) -> Result<(Col<S>, UpdateInfo), FilterError> {
    let (m, n) = h.shape();
    let req = srif_update_scratch::<S>(n, m, Par::Seq);
    let (dx, info) = run_with_dx(n, req, |dx, stack| {
        srif_update_in_place(rinfo.as_mut(), h, r, dx, Par::Seq, stack)
    });
    Ok((dx, info?))
}

/// Where the old IMU pose goes in [`srif_propagate`].
#[derive(Clone, Copy, Debug)]
pub struct KeepPose<S> {
    /// Column (in the state after propagation) where the old pose's 6 states are inserted.
    pub at: usize,
    /// `(c, j)`: the kept clone is `pose + j·δx[c]` (time offset state `c`, Li–Mourikis), so the
    /// old pose is substituted by `clone − j·δt_d`.
    pub td: Option<(usize, [S; 6])>,
}

/// Number of leading IMU states the SRIF propagation replaces.
pub const SRIF_NI: usize = 15;

/// SRIF propagation by the process factor (information form of seed 000 eq. 18): the state
/// `[x_I (15) | x_rest]` with `Λ = RᵀR` gains the new IMU state `y = Φ x_I + w`,
/// `w ~ N(0, WᵀW)` (`W` upper triangular, so `W⁻ᵀ` whitens the factor rows
/// `W⁻ᵀ [−Φ | I] [x_I; y]`), and `x_I` is eliminated by one staircase QR of
/// `[[W⁻ᵀ(−Φ) W⁻ᵀ 0], [R_I 0 R_rest]]` with the eliminated columns first. Eliminating the leading
/// variables of a square-root information matrix only drops their rows, which is why the IMU
/// state comes first.
///
/// With `keep`, only the velocity and biases of `x_I` are eliminated and its pose stays as a
/// clone at `keep.at`: the square-root-information counterpart of cloning.
/// Returns the new `R` over `[y | x_rest]` (with the kept pose inserted).
pub fn srif_propagate<S: SqrtScalar>(
    rinfo: MatRef<'_, S>,
    phi: MatRef<'_, S>,
    w_half: MatRef<'_, S>,
    keep: Option<KeepPose<S>>,
) -> Result<Mat<S>, FilterError> {
    let ni = SRIF_NI;
    let n = rinfo.nrows();
    assert!(rinfo.ncols() == n && n >= ni && phi.shape() == (ni, ni) && w_half.shape() == (ni, ni));
    if !(0..ni).all(|i| w_half[(i, i)].finite() && w_half[(i, i)] != zero::<S>()) {
        return Err(FilterError::NotPositiveDefinite {
            what: "process noise (SRIF propagation)",
        });
    }
    // process rows W⁻ᵀ [−Φ | I]
    let mut proc = Mat::<S>::from_fn(ni, 2 * ni, |i, j| {
        if j < ni {
            -phi[(i, j)]
        } else if j - ni == i {
            S::c(1.0)
        } else {
            zero()
        }
    });
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        w_half.transpose(),
        proc.as_mut(),
        Par::Seq,
    );
    // column map: eliminated first, then y, then the rest (with the kept pose inserted)
    let (nel, at) = match keep {
        None => (ni, usize::MAX),
        Some(k) => {
            assert!(k.at >= ni && k.at <= n);
            (ni - 6, k.at)
        }
    };
    let nc = n + ni;
    // internal column j of the old state → column of the stacked matrix
    let map = |j: usize| -> usize {
        match keep {
            None => {
                if j < ni {
                    j
                } else {
                    j + ni
                }
            }
            Some(_) => {
                if j < 6 {
                    at + nel + (j) // pose → inserted clone: y (15) + rest before `at` shift
                } else if j < ni {
                    j - 6
                } else if j < at {
                    j + nel
                } else {
                    j + ni
                }
            }
        }
    };
    let ycol = nel;
    let mut w = Mat::<S>::zeros(ni + n, nc);
    for i in 0..ni {
        for j in 0..ni {
            w[(i, map(j))] = proc[(i, j)];
            w[(i, ycol + j)] = proc[(i, ni + j)];
        }
    }
    for i in 0..n {
        for j in i..n {
            w[(ni + i, map(j))] = rinfo[(i, j)];
        }
    }
    if let Some(KeepPose {
        td: Some((c, jt)), ..
    }) = keep
    {
        // pose_old = clone − j·δt_d: the t_d column gains −Σ_k (clone column k)·j_k
        let tc = map(c);
        let c0 = map(0);
        for i in 0..ni + n {
            let mut acc = zero::<S>();
            for (k, &jk) in jt.iter().enumerate() {
                acc += w[(i, c0 + k)] * jk;
            }
            w[(i, tc)] -= acc;
        }
    }
    let mut buf = MemBuffer::new(staircase_qr_scratch::<S>(ni + n, nc, Par::Seq));
    staircase_qr_in_place(w.as_mut(), nc, Par::Seq, MemStack::new(&mut buf));
    let m = nc - nel;
    let out = Mat::<S>::from_fn(m, m, |i, j| {
        if i <= j {
            w[(nel + i, nel + j)]
        } else {
            zero()
        }
    });
    check_diag(out.as_ref(), "SRIF factor R after propagation")?;
    Ok(out)
}

fn check_diag<S: SqrtScalar>(r: MatRef<'_, S>, what: &'static str) -> Result<(), FilterError> {
    if (0..r.nrows()).all(|i| r[(i, i)].finite() && r[(i, i)] != zero::<S>()) {
        Ok(())
    } else {
        Err(FilterError::NotFinite { what })
    }
}

/// Marginalizes the states `drop` (sorted, unique) of `Λ = RᵀR`: the dropped columns are moved
/// first and the staircase QR re-triangularizes; the trailing block is the marginal's factor.
/// Unlike the covariance form (column removal, eq. 19), states in the middle fill in everything
/// before them.
pub fn srif_marginalize<S: SqrtScalar>(rinfo: MatRef<'_, S>, drop: &[usize]) -> Mat<S> {
    let n = rinfo.nrows();
    let k = drop.len();
    let mut order: Vec<usize> = drop.to_vec();
    order.extend((0..n).filter(|j| drop.binary_search(j).is_err()));
    let mut w = Mat::<S>::from_fn(n, n, |i, j| {
        let c = order[j];
        if i <= c { rinfo[(i, c)] } else { zero() }
    });
    let mut buf = MemBuffer::new(staircase_qr_scratch::<S>(n, n, Par::Seq));
    staircase_qr_in_place(w.as_mut(), n, Par::Seq, MemStack::new(&mut buf));
    Mat::from_fn(n - k, n - k, |i, j| {
        if i <= j { w[(k + i, k + j)] } else { zero() }
    })
}

/// SLAM feature initialization in information form (the counterpart of eqs. 24–27): from the
/// whitened `r = H_x δx + H_f δf + n` (m > p rows) the P-QR of `H_f` gives `p` feature rows
/// `[H′_x2 | F | r₂]` and `m − p` nullspace rows. The feature rows are appended to
/// `[[R, 0], [0, 0]]` and triangularized; since `F` is invertible they leave the marginal of `x`
/// unchanged (as the EKF augmentation does) and the solution is `δx = 0`, `δf = F⁻¹ r₂`.
/// Returns `(R′, δf, H_null, r_null)`; `H_null` spans the columns of `hx`.
#[allow(clippy::type_complexity)]
pub fn srif_append_feature<S: SqrtScalar>(
    rinfo: MatRef<'_, S>,
    hx_rows: impl Fn(MatRef<'_, S>) -> Mat<S>,
    hx: MatRef<'_, S>,
    hf: MatRef<'_, S>,
    r: ColRef<'_, S>,
) -> Result<(Mat<S>, Col<S>, Mat<S>, Col<S>), FilterError> {
    let n = rinfo.nrows();
    let (m, p) = hf.shape();
    let ne = hx.ncols();
    assert!(hx.nrows() == m && r.nrows() == m && m > p);
    let e = Mat::<S>::from_fn(m, ne + 1, |i, j| if j < ne { hx[(i, j)] } else { r[i] });
    let (f, qe, _) = super::qr::pqr_apply(hf, e.as_ref());
    if !(0..p).all(|i| f[(i, i)].finite() && f[(i, i)] != zero::<S>()) {
        return Err(FilterError::SingularFeatureJacobian { min_abs_diag: 0.0 });
    }
    // feature rows over the filter's own columns
    let hx2 = hx_rows(qe.submatrix(m - p, 0, p, ne));
    assert!(hx2.ncols() == n);
    let mut rext = Mat::<S>::zeros(n + p, n + p);
    rext.as_mut()
        .submatrix_mut(0, 0, n, n)
        .copy_from_triangular_upper(rinfo);
    let h = Mat::<S>::from_fn(
        p,
        n + p,
        |i, j| if j < n { hx2[(i, j)] } else { f[(i, j - n)] },
    );
    let r2 = qe.col(ne).subrows(m - p, p).to_owned();
    let (dx, _) = srif_update(&mut rext, h.as_ref(), r2.as_ref())?;
    let df = dx.subrows(n, p).to_owned();
    Ok((
        rext,
        df,
        qe.submatrix(0, 0, m - p, ne).to_owned(),
        qe.col(ne).subrows(0, m - p).to_owned(),
    ))
}

/// Covariance block `T P Tᵀ` (f64) of linear combinations `T` (k × n) of the states of
/// `Λ = RᵀR`: `Y = R⁻ᵀ Tᵀ` by forward substitution, then `YᵀY`.
pub fn srif_covariance_of<S: SqrtScalar>(rinfo: MatRef<'_, S>, t: MatRef<'_, f64>) -> Mat<f64> {
    let n = rinfo.nrows();
    assert_eq!(t.ncols(), n);
    let r64 = Mat::<f64>::from_fn(n, n, |i, j| if i <= j { rinfo[(i, j)].f64() } else { 0.0 });
    let mut y = t.transpose().to_owned();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        r64.as_ref().transpose(),
        y.as_mut(),
        Par::Seq,
    );
    y.transpose() * &y
}
