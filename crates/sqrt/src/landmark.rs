//! Landmark blocks with in-place nullspace projection (seed 001 §4.1, after Demmel et al. 2021).
//!
//! One landmark's linearized observations live in one dense **row-major** buffer
//!
//! ```text
//!   cols:  [ Jp (6·k) | pad | Jl (3) | r ]        rows: 2·n_obs observation rows + 3 damping rows
//! ```
//!
//! where `k` is the number of poses that **observe** (or host) the landmark — not the whole
//! window as in Basalt, whose full-width blocks waste memory and FLOPs on zero columns. Each pose
//! slot carries the global column offset of its 6 pose columns in the reduced camera system (RCS).
//! The pad makes the row stride a multiple of 16 scalars, so every row is a whole number of SIMD
//! vectors on every ISA (AVX-512 f32 = 16 lanes) and the kernels in [`crate::kernels`] need no
//! tail handling.
//!
//! [`LandmarkBlock::qr_in_place`] applies 3 Householder reflections `Qᵀ = (Q1 Q2)ᵀ` of `Jl` to
//! whole rows. Afterwards rows 0..3 hold `[Q1ᵀJp | R | Q1ᵀr]` and rows 3..2n+3 hold
//! `[Q2ᵀJp | 0 | Q2ᵀr]` (the 3 damping rows stay zero while undamped): the RCS consumes
//! `(Q2ᵀJp, Q2ᵀr)`, back-substitution consumes the top rows.

use crate::SqrtScalar;
use crate::smoother_error::SmootherError;
use crate::util::{hypot, sqrt, zero};
use faer::MatRef;
use faer::dyn_stack::{MemStack, StackReq};
use nalgebra::{SMatrix, Vector2, Vector3};

/// Tangent dimension of one pose slot.
pub const POSE_DIM: usize = 6;
/// Landmark dimension (bearing 2 + inverse distance 1).
pub const LM_DIM: usize = 3;
/// Row strides are multiples of this many scalars.
const ROW_ALIGN: usize = 16;

/// Where a block is in its life cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockState {
    /// Filled with `[Jp | Jl | r]`, not yet factored.
    Linearized,
    /// After [`LandmarkBlock::qr_in_place`].
    Factored,
    /// After [`LandmarkBlock::damp`] (undo with [`LandmarkBlock::undamp`]).
    Damped,
}

impl BlockState {
    fn name(self) -> &'static str {
        match self {
            BlockState::Linearized => "Linearized",
            BlockState::Factored => "Factored",
            BlockState::Damped => "Damped",
        }
    }
}

/// One landmark's dense Jacobian block; see the module docs for the layout.
#[derive(Clone, Debug)]
pub struct LandmarkBlock<S> {
    data: Vec<S>,
    poses: Vec<usize>,
    n_obs: usize,
    stride: usize,
    jl: usize,
    state: BlockState,
    /// The 6 Givens rotations (c, s) of the last damping, in application order.
    givens: [(S, S); 6],
    lambda: S,
}

impl<S: SqrtScalar> Default for LandmarkBlock<S> {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            poses: Vec::new(),
            n_obs: 0,
            stride: 0,
            jl: 0,
            state: BlockState::Linearized,
            givens: [(zero(), zero()); 6],
            lambda: zero(),
        }
    }
}

/// Column of the first landmark column for `k` pose slots, and the row stride.
fn layout(k: usize) -> (usize, usize) {
    let jp = POSE_DIM * k;
    let stride = (jp + LM_DIM + 1).div_ceil(ROW_ALIGN) * ROW_ALIGN;
    (stride - LM_DIM - 1, stride)
}

impl<S: SqrtScalar> LandmarkBlock<S> {
    /// A zeroed block for `n_obs` observations by the poses whose RCS column offsets are given.
    pub fn new(n_obs: usize, pose_offsets: &[usize]) -> Result<Self, SmootherError> {
        let mut b = Self::default();
        b.reset(n_obs, pose_offsets)?;
        Ok(b)
    }

    /// Reserves room for `n_obs` observations of `n_poses` poses, so later
    /// [`reset`](Self::reset)s up to that size allocate nothing (a sliding window bounds both:
    /// at most one observation per frame and camera).
    pub fn reserve(&mut self, n_obs: usize, n_poses: usize) {
        let (_, stride) = layout(n_poses);
        let need = (2 * n_obs + LM_DIM) * stride;
        self.data.reserve(need.saturating_sub(self.data.len()));
        self.poses.reserve(n_poses.saturating_sub(self.poses.len()));
    }

    /// Re-shapes and zeroes the block, reusing its allocation (no allocation once warm).
    pub fn reset(&mut self, n_obs: usize, pose_offsets: &[usize]) -> Result<(), SmootherError> {
        if n_obs < 2 {
            return Err(SmootherError::TooFewObservations { n_obs });
        }
        for (i, &o) in pose_offsets.iter().enumerate() {
            if pose_offsets[..i].contains(&o) {
                return Err(SmootherError::DuplicatePose { offset: o });
            }
        }
        let (jl, stride) = layout(pose_offsets.len());
        self.poses.clear();
        self.poses.extend_from_slice(pose_offsets);
        self.n_obs = n_obs;
        self.jl = jl;
        self.stride = stride;
        self.data.clear();
        self.data.resize((2 * n_obs + LM_DIM) * stride, zero());
        self.state = BlockState::Linearized;
        self.lambda = zero();
        Ok(())
    }

    /// Number of observations.
    pub fn n_obs(&self) -> usize {
        self.n_obs
    }
    /// Rows of the buffer: 2·n_obs + 3.
    pub fn n_rows(&self) -> usize {
        2 * self.n_obs + LM_DIM
    }
    /// Row stride (scalars).
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// Global RCS column offset of every pose slot.
    pub fn pose_offsets(&self) -> &[usize] {
        &self.poses
    }
    /// Number of pose columns, 6·k.
    pub fn n_pose_cols(&self) -> usize {
        POSE_DIM * self.poses.len()
    }
    /// First landmark column.
    pub fn jl_col(&self) -> usize {
        self.jl
    }
    /// Residual column.
    pub fn r_col(&self) -> usize {
        self.jl + LM_DIM
    }
    /// Current state.
    pub fn state(&self) -> BlockState {
        self.state
    }
    /// Row `i` (full stride).
    pub fn row(&self, i: usize) -> &[S] {
        &self.data[i * self.stride..(i + 1) * self.stride]
    }
    /// The whole row-major buffer (`n_rows() · stride()` scalars).
    pub(crate) fn data(&self) -> &[S] {
        &self.data
    }
    /// Mutable row `i` (full stride); for filling the block directly.
    pub fn row_mut(&mut self, i: usize) -> &mut [S] {
        &mut self.data[i * self.stride..(i + 1) * self.stride]
    }

    /// Adds a 2×6 pose Jacobian of observation `obs` into pose slot `slot` (host and target
    /// Jacobians of one observation are both *added*, as in Basalt).
    pub fn add_pose_jacobian(&mut self, obs: usize, slot: usize, j: &SMatrix<S, 2, POSE_DIM>) {
        let c0 = POSE_DIM * slot;
        for r in 0..2 {
            let row = self.row_mut(2 * obs + r);
            for c in 0..POSE_DIM {
                row[c0 + c] += j[(r, c)];
            }
        }
    }

    /// Sets the 2×3 landmark Jacobian of observation `obs`.
    pub fn set_landmark_jacobian(&mut self, obs: usize, j: &SMatrix<S, 2, LM_DIM>) {
        let jl = self.jl;
        for r in 0..2 {
            let row = self.row_mut(2 * obs + r);
            for c in 0..LM_DIM {
                row[jl + c] = j[(r, c)];
            }
        }
    }

    /// Sets the residual of observation `obs`.
    pub fn set_residual(&mut self, obs: usize, r: &Vector2<S>) {
        let rc = self.r_col();
        self.row_mut(2 * obs)[rc] = r[0];
        self.row_mut(2 * obs + 1)[rc] = r[1];
    }

    /// Multiplies the two rows of observation `obs` by `w` (e.g. √(Huber weight)/σ).
    pub fn scale_observation(&mut self, obs: usize, w: S) {
        let n = self.r_col() + 1;
        for r in 0..2 {
            for v in &mut self.row_mut(2 * obs + r)[..n] {
                *v *= w;
            }
        }
    }

    /// Cost ½‖r‖² of the block. Orthogonal transforms keep the residual column's norm, so this
    /// is the same in every state.
    pub fn cost(&self) -> S {
        let rc = self.r_col();
        let mut s = zero::<S>();
        for i in 0..self.n_rows() {
            let v = self.data[i * self.stride + rc];
            s += v * v;
        }
        S::c(0.5) * s
    }

    /// The whole buffer as a row-major view (rows × stride).
    pub fn as_mat(&self) -> MatRef<'_, S> {
        MatRef::from_row_major_slice_with_stride(
            &self.data,
            self.n_rows(),
            self.stride,
            self.stride,
        )
    }

    /// The raw nullspace rows 3..2n+3 (full stride, row-major); valid after QR.
    pub fn nullspace_rows(&self) -> &[S] {
        &self.data[LM_DIM * self.stride..]
    }

    /// Nullspace rows `Q2ᵀJp` (2·n_obs × 6k, including the 3 damping rows); valid after QR.
    pub fn nullspace_jp(&self) -> MatRef<'_, S> {
        self.as_mat().get(LM_DIM.., ..self.n_pose_cols())
    }

    /// Nullspace residual `Q2ᵀr` (2·n_obs × 1); valid after QR.
    pub fn nullspace_r(&self) -> MatRef<'_, S> {
        let rc = self.r_col();
        self.as_mat().get(LM_DIM.., rc..rc + 1)
    }

    /// Landmark part of the linearized block, `(Jl, r)` rows 0..2n (valid before QR).
    pub fn jl_r(&self) -> (MatRef<'_, S>, MatRef<'_, S>) {
        let m = 2 * self.n_obs;
        let a = self.as_mat();
        (
            a.get(..m, self.jl..self.jl + LM_DIM),
            a.get(..m, self.r_col()..self.r_col() + 1),
        )
    }

    /// Pose part `Jp` rows 0..2n (valid before QR).
    pub fn jp(&self) -> MatRef<'_, S> {
        self.as_mat().get(..2 * self.n_obs, ..self.n_pose_cols())
    }

    /// Scratch needed by [`qr_in_place`](Self::qr_in_place) for `n_obs` observations.
    pub fn qr_scratch(n_obs: usize) -> StackReq {
        let m = 2 * n_obs;
        StackReq::all_of(&[
            faer::linalg::temp_mat_scratch::<S>(m, LM_DIM),
            StackReq::new::<S>(LM_DIM * m),
        ])
    }

    /// `Ok` if the block is in state `needed`, else the [`SmootherError::WrongState`] of `op`.
    fn require_state(&self, needed: BlockState, op: &'static str) -> Result<(), SmootherError> {
        if self.state == needed {
            Ok(())
        } else {
            Err(SmootherError::WrongState {
                op,
                needed: needed.name(),
                actual: self.state.name(),
            })
        }
    }

    /// In-place nullspace projection: QR of the landmark columns, `Qᵀ` applied to whole rows
    /// (seed 001 §4.1). The 3 reflectors are formed on a copy of `Jl` and then applied as one
    /// block reflector `Qᵀ = I − V T⁻ᵀ Vᵀ` (compact WY) by a SIMD kernel that sweeps the rows
    /// twice per column panel ([`crate::kernels::apply_reflector3_rows`]).
    pub fn qr_in_place(&mut self, stack: &mut MemStack) -> Result<(), SmootherError> {
        self.require_state(BlockState::Linearized, "qr_in_place")?;
        let m = 2 * self.n_obs;
        let (jl, stride, rows) = (self.jl, self.stride, self.n_rows());
        // Jl copied row by row (m × 3 row-major), factored in place
        let (mut vr, _) = stack.make_with::<S>(LM_DIM * m, |_| zero());
        for (i, dst) in vr.chunks_exact_mut(LM_DIM).enumerate() {
            dst.copy_from_slice(&self.data[i * stride + jl..i * stride + jl + LM_DIM]);
        }
        let mut tau = [S::c(f64::INFINITY); LM_DIM];
        householder_qr_rows3(&mut vr, &mut tau);
        // keep R, then turn the top of V into its unit upper-trapezoidal form
        let mut r = [[zero::<S>(); LM_DIM]; LM_DIM];
        for i in 0..LM_DIM {
            for c in 0..LM_DIM {
                if i <= c {
                    r[i][c] = vr[LM_DIM * i + c];
                    vr[LM_DIM * i + c] = if i == c { S::c(1.0) } else { zero() };
                }
            }
        }
        // T = diag(τ) + strictly-upper(VᵀV)
        let mut t = [[zero::<S>(); LM_DIM]; LM_DIM];
        for j in 0..LM_DIM {
            t[j][j] = tau[j];
        }
        for row in vr.chunks_exact(LM_DIM) {
            t[0][1] += row[0] * row[1];
            t[0][2] += row[0] * row[2];
            t[1][2] += row[1] * row[2];
        }
        crate::kernels::apply_reflector3_rows(
            &mut self.data[..m * stride],
            m,
            stride,
            &vr,
            inv_upper3_transposed(&t),
        );
        // Landmark columns are exactly [R; 0] after the reflection: store them exactly.
        for (i, row) in self.data.chunks_exact_mut(stride).enumerate().take(rows) {
            let dst = &mut row[jl..jl + LM_DIM];
            match r.get(i) {
                Some(ri) => dst.copy_from_slice(ri),
                None => dst.fill(zero()),
            }
        }
        self.state = BlockState::Factored;
        Ok(())
    }

    /// The 3×3 upper-triangular `R` of the landmark columns (valid after QR).
    pub fn r_landmark(&self) -> SMatrix<S, LM_DIM, LM_DIM> {
        SMatrix::from_fn(|i, j| {
            if i <= j {
                self.data[i * self.stride + self.jl + j]
            } else {
                zero()
            }
        })
    }

    /// Landmark damping `λ‖δl‖²`: puts √λ on the landmark diagonal of the 3 damping rows and
    /// re-triangularizes with 6 Givens rotations on whole rows; the rotations are stored so that
    /// [`undamp`](Self::undamp) can undo them.
    pub fn damp(&mut self, lambda: S) -> Result<(), SmootherError> {
        self.require_state(BlockState::Factored, "damp")?;
        let (jl, stride, m) = (self.jl, self.stride, 2 * self.n_obs);
        let sl = sqrt(lambda);
        for j in 0..LM_DIM {
            self.data[(m + j) * stride + jl + j] = sl;
        }
        let mut g = 0;
        // Damping row m+j has its only non-zero at landmark column j; eliminate columns j..3 of it
        // against R rows j..3 (each rotation fills in the columns to its right).
        for j in 0..LM_DIM {
            for c in j..LM_DIM {
                let a = self.data[c * stride + jl + c];
                let b = self.data[(m + j) * stride + jl + c];
                let h = hypot(a, b);
                let (cs, sn) = if h == zero() {
                    (S::c(1.0), zero())
                } else {
                    (a / h, b / h)
                };
                self.rotate_rows(c, m + j, cs, sn);
                self.data[(m + j) * stride + jl + c] = zero();
                self.givens[g] = (cs, sn);
                g += 1;
            }
        }
        self.lambda = lambda;
        self.state = BlockState::Damped;
        Ok(())
    }

    /// Undoes [`damp`](Self::damp): applies the stored rotations transposed in reverse order and
    /// clears the damping rows (exactly), restoring the factored block up to rounding.
    pub fn undamp(&mut self) -> Result<(), SmootherError> {
        self.require_state(BlockState::Damped, "undamp")?;
        let m = 2 * self.n_obs;
        let mut g = 6;
        for j in (0..LM_DIM).rev() {
            for c in (j..LM_DIM).rev() {
                g -= 1;
                let (cs, sn) = self.givens[g];
                self.rotate_rows(c, m + j, cs, -sn);
            }
        }
        let (jl, stride) = (self.jl, self.stride);
        for v in &mut self.data[m * stride..] {
            *v = zero();
        }
        for i in 0..LM_DIM {
            for c in 0..i {
                self.data[i * stride + jl + c] = zero();
            }
        }
        self.lambda = zero();
        self.state = BlockState::Factored;
        Ok(())
    }

    /// `[row p; row q] ← [c s; −s c]·[row p; row q]` over the whole stride.
    fn rotate_rows(&mut self, p: usize, q: usize, c: S, s: S) {
        debug_assert!(p < q);
        let st = self.stride;
        let (head, tail) = self.data.split_at_mut(q * st);
        let rp = &mut head[p * st..(p + 1) * st];
        let rq = &mut tail[..st];
        for (x, y) in rp.iter_mut().zip(rq.iter_mut()) {
            let (a, b) = (*x, *y);
            *x = c * a + s * b;
            *y = c * b - s * a;
        }
    }

    /// `Jp·δx` for one row of the block, gathering `δx` through the pose slots.
    fn jp_dx(&self, row: &[S], dx: &[S]) -> S {
        let mut s = zero::<S>();
        for (k, &o) in self.poses.iter().enumerate() {
            for c in 0..POSE_DIM {
                s += row[POSE_DIM * k + c] * dx[o + c];
            }
        }
        s
    }

    /// The landmark increment `δl = −R⁻¹(Q1ᵀr + Q1ᵀJp·δx)` of
    /// [`back_substitute`](Self::back_substitute) alone (3 rows of work).
    pub fn landmark_increment(&self, dx: &[S]) -> Result<Vector3<S>, SmootherError> {
        if self.state == BlockState::Linearized {
            return Err(SmootherError::WrongState {
                op: "landmark_increment",
                needed: "Factored or Damped",
                actual: self.state.name(),
            });
        }
        for &o in &self.poses {
            if o + POSE_DIM > dx.len() {
                return Err(SmootherError::ColumnsOutOfRange {
                    what: "landmark_increment",
                    offset: o,
                    end: o + POSE_DIM,
                    n: dx.len(),
                });
            }
        }
        let rc = self.r_col();
        let mut rhs = Vector3::<S>::zeros();
        for i in 0..LM_DIM {
            let row = self.row(i);
            rhs[i] = row[rc] + self.jp_dx(row, dx);
        }
        let r = self.r_landmark();
        let mut dl = Vector3::<S>::zeros();
        for i in (0..LM_DIM).rev() {
            // R δl = −rhs, solved upwards
            let mut s = rhs[i];
            for c in i + 1..LM_DIM {
                s += r[(i, c)] * dl[c];
            }
            let d = r[(i, i)];
            let x = -s / d;
            if !x.finite() {
                return Err(SmootherError::SingularLandmark {
                    index: i,
                    value: d.f64(),
                });
            }
            dl[i] = x;
        }
        Ok(dl)
    }

    /// `½‖Q1ᵀr‖²` (f64): the block's model cost decrease at `δx = 0` with the landmark moved
    /// to its optimum. For an undamped factored block,
    /// `back_substitute(δx).1 = this − (b_lᵀδx + ½δxᵀH_lδx)` with its RCS part `(H_l, b_l)`, so
    /// the optimizer gets the whole model decrease from the RCS without a pass over the blocks.
    pub fn eliminated_decrease(&self) -> f64 {
        let rc = self.r_col();
        0.5 * (0..LM_DIM)
            .map(|i| self.row(i)[rc].f64().powi(2))
            .sum::<f64>()
    }

    /// Landmark increment `δl = −R⁻¹(Q1ᵀr + Q1ᵀJp·δx)` for the global pose increment `dx`
    /// (seed 001 §3.1.4), and the block's model cost decrease
    /// `E(0) − E_model(δx, δl) = −(Jδ)ᵀ(r + ½Jδ)` of the **undamped** linear model.
    pub fn back_substitute(&self, dx: &[S]) -> Result<(Vector3<S>, S), SmootherError> {
        let dl = self.landmark_increment(dx)?;
        let (jl, rc) = (self.jl, self.r_col());
        let jp_dx = |row: &[S]| self.jp_dx(row, dx);
        let mut dec = zero::<S>();
        for i in 0..self.n_rows() {
            let row = self.row(i);
            let mut q = jp_dx(row);
            if i < LM_DIM {
                for c in i..LM_DIM {
                    q += row[jl + c] * dl[c];
                }
            }
            dec -= q * (row[rc] + S::c(0.5) * q);
        }
        if self.state == BlockState::Damped {
            dec += S::c(0.5) * self.lambda * dl.norm_squared();
        }
        Ok((dl, dec))
    }
}

/// `(T⁻¹)ᵀ` of an upper-triangular 3×3 `T` (∞ on the diagonal gives an identity reflector).
fn inv_upper3_transposed<S: SqrtScalar>(t: &[[S; 3]; 3]) -> [[S; 3]; 3] {
    let one = S::c(1.0);
    let (a, b, c) = (one / t[0][0], one / t[1][1], one / t[2][2]);
    let i01 = -t[0][1] * a * b;
    let i12 = -t[1][2] * b * c;
    let i02 = -(t[0][1] * i12 + t[0][2] * c) * a;
    let z = zero::<S>();
    [[a, z, z], [i01, b, z], [i02, i12, c]]
}

/// Householder QR of an m×3 **row-major** panel in place (LAPACK-style storage: R on and above
/// the diagonal, the reflectors' essential parts below). `tau[j]` receives faer's factor
/// `τ = ½‖v‖²` of `H_j = I − v vᵀ/τ` (∞ for an identity reflector).
fn householder_qr_rows3<S: SqrtScalar>(a: &mut [S], tau: &mut [S; LM_DIM]) {
    let m = a.len() / LM_DIM;
    for j in 0..LM_DIM.min(m) {
        let mut tail2 = zero::<S>();
        for row in a[LM_DIM * (j + 1)..].chunks_exact(LM_DIM) {
            tail2 += row[j] * row[j];
        }
        let head = a[LM_DIM * j + j];
        if tail2 == zero() {
            tau[j] = S::c(f64::INFINITY);
            continue;
        }
        let norm = sqrt(head * head + tail2);
        let beta = if head >= zero() { -norm } else { norm };
        let inv = S::c(1.0) / (head - beta);
        let mut ess2 = zero::<S>();
        for row in a[LM_DIM * (j + 1)..].chunks_exact_mut(LM_DIM) {
            row[j] *= inv;
            ess2 += row[j] * row[j];
        }
        a[LM_DIM * j + j] = beta;
        let t = S::c(0.5) * (S::c(1.0) + ess2);
        tau[j] = t;
        for c in j + 1..LM_DIM {
            let mut d = a[LM_DIM * j + c];
            for row in a[LM_DIM * (j + 1)..].chunks_exact(LM_DIM) {
                d += row[j] * row[c];
            }
            let k = -d / t;
            a[LM_DIM * j + c] += k;
            for row in a[LM_DIM * (j + 1)..].chunks_exact_mut(LM_DIM) {
                let e = row[j];
                row[c] += k * e;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linearization::LandmarkLinearization;
    use crate::smoother_testutil::{
        dense_schur, gauss, local_hb, random_block, rel, rng, schur_of,
    };
    use faer::dyn_stack::MemBuffer;

    fn qr<S: SqrtScalar>(b: &mut LandmarkBlock<S>) {
        let mut buf = MemBuffer::new(LandmarkBlock::<S>::qr_scratch(b.n_obs()));
        b.qr_in_place(MemStack::new(&mut buf)).unwrap();
    }

    /// Nullspace projection vs explicit landmark Schur complement: H, b, cost, δl and the model
    /// cost change (seed 001 §4.1; Basalt's test_linearization identity).
    fn ns_equals_sc<S: SqrtScalar>(tol: f64, jl_scale: [f64; 3], seed: u64) {
        let mut r = rng(seed);
        for case in 0..20 {
            let k = 2 + case % 4;
            let n_obs = 2 + (case * 7) % 12;
            let offs: Vec<usize> = (0..k).map(|i| 6 * (k - 1 - i) + 15 * (i % 2)).collect();
            let n = offs.iter().max().unwrap() + 6;
            let blk = random_block::<S>(&mut r, n_obs, &offs, jl_scale);
            let p = blk.n_pose_cols();
            let sc = schur_of(&blk, S::c(0.0));
            let (hs, bs) = local_hb(&sc, p);
            // the SC block itself against a dense f64 oracle
            let (hd, bd) = dense_schur(&blk, 0.0);
            assert!(rel(hs.as_ref(), hd.as_ref()) < tol, "SC H case {case}");
            assert!(rel(bs.as_ref(), bd.as_ref()) < tol, "SC b case {case}");
            let cost0 = blk.cost().f64();
            let mut ns = blk.clone();
            qr(&mut ns);
            let (hn, bn) = local_hb(&ns, p);
            assert!(
                rel(hn.as_ref(), hs.as_ref()) < tol,
                "H case {case}: {}",
                rel(hn.as_ref(), hs.as_ref())
            );
            assert!(rel(bn.as_ref(), bs.as_ref()) < tol, "b case {case}");
            assert!((ns.cost().f64() - cost0).abs() <= tol * cost0);
            // Jl columns are exactly [R; 0]
            for i in LM_DIM..ns.n_rows() {
                for c in 0..LM_DIM {
                    assert_eq!(ns.row(i)[ns.jl_col() + c], S::c(0.0));
                }
            }
            let dx: Vec<S> = (0..n).map(|_| S::c(0.1 * gauss(&mut r))).collect();
            let (dl_ns, dec_ns) = ns.back_substitute(&dx).unwrap();
            let (dl_sc, dec_sc) = sc.back_substitute(&dx).unwrap();
            let e = (dl_ns - dl_sc).norm().f64() / dl_sc.norm().f64();
            assert!(e < tol * 10.0, "δl case {case}: {e}");
            let scale = dec_sc.f64().abs().max(cost0);
            assert!(
                (dec_ns.f64() - dec_sc.f64()).abs() < tol * scale * 10.0,
                "model cost case {case}"
            );
        }
    }

    #[test]
    fn nullspace_equals_schur_f64() {
        ns_equals_sc::<f64>(1e-8, [1.0, 1.0, 1.0], 1);
    }
    #[test]
    fn nullspace_equals_schur_f32() {
        ns_equals_sc::<f32>(2e-4, [1.0, 1.0, 1.0], 2);
    }
    #[test]
    fn nullspace_equals_schur_ill_conditioned_f64() {
        // inverse-distance column 1e-3 of the bearing ones: H_ll condition ~1e6
        ns_equals_sc::<f64>(1e-8, [1.0, 1.0, 1e-3], 3);
    }
    #[test]
    fn nullspace_equals_schur_ill_conditioned_f32() {
        ns_equals_sc::<f32>(2e-3, [1.0, 1.0, 3e-2], 4);
    }

    /// Givens damping equals the damped Schur complement; undamping restores the block.
    fn damping<S: SqrtScalar>(tol: f64, seed: u64) {
        let mut r = rng(seed);
        for case in 0..10 {
            let offs = [0usize, 12, 6];
            let n_obs = 2 + case;
            let blk = random_block::<S>(&mut r, n_obs, &offs, [1.0, 1.0, 0.3]);
            let lambda = S::c(0.5 * (case + 1) as f64);
            let p = blk.n_pose_cols();
            let sc = schur_of(&blk, lambda);
            let (hs, bs) = local_hb(&sc, p);
            let (hd, _) = dense_schur(&blk, lambda.f64());
            assert!(
                rel(hs.as_ref(), hd.as_ref()) < tol,
                "damped SC H case {case}"
            );
            let mut ns = blk.clone();
            qr(&mut ns);
            let before = ns.clone();
            ns.damp(lambda).unwrap();
            let (hn, bn) = local_hb(&ns, p);
            assert!(rel(hn.as_ref(), hs.as_ref()) < tol, "damped H case {case}");
            assert!(rel(bn.as_ref(), bs.as_ref()) < tol, "damped b case {case}");
            let dx: Vec<S> = (0..18).map(|_| S::c(0.1 * gauss(&mut r))).collect();
            let (dl_ns, dec_ns) = ns.back_substitute(&dx).unwrap();
            let (dl_sc, dec_sc) = sc.back_substitute(&dx).unwrap();
            assert!(
                (dl_ns - dl_sc).norm().f64() < tol * 10.0 * dl_sc.norm().f64(),
                "damped δl case {case}"
            );
            let scale = dec_sc.f64().abs().max(blk.cost().f64());
            assert!(
                (dec_ns.f64() - dec_sc.f64()).abs() < tol * 10.0 * scale,
                "damped model cost case {case}"
            );
            ns.undamp().unwrap();
            assert!(
                rel(ns.as_mat(), before.as_mat()) < tol,
                "undamp case {case}"
            );
            for i in 2 * n_obs..ns.n_rows() {
                assert!(ns.row(i).iter().all(|v| *v == S::c(0.0)));
            }
        }
    }

    #[test]
    fn givens_damping_f64() {
        damping::<f64>(1e-10, 5);
    }
    #[test]
    fn givens_damping_f32() {
        damping::<f32>(2e-5, 6);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(
            LandmarkBlock::<f64>::new(1, &[0]),
            Err(SmootherError::TooFewObservations { n_obs: 1 })
        ));
        assert!(matches!(
            LandmarkBlock::<f64>::new(3, &[0, 6, 0]),
            Err(SmootherError::DuplicatePose { offset: 0 })
        ));
        let mut r = rng(7);
        let mut b = random_block::<f64>(&mut r, 3, &[0, 6], [1.0; 3]);
        assert!(b.back_substitute(&[0.0; 12]).is_err()); // not factored
        assert!(b.damp(1.0).is_err());
        qr(&mut b);
        assert!(matches!(
            b.back_substitute(&[0.0; 6]),
            Err(SmootherError::ColumnsOutOfRange { .. })
        ));
        // a landmark whose Jacobian is zero is not observable
        let mut z = LandmarkBlock::<f64>::new(2, &[0]).unwrap();
        z.set_residual(0, &Vector2::new(1.0, 0.0));
        qr(&mut z);
        assert!(matches!(
            z.back_substitute(&[0.0; 6]),
            Err(SmootherError::SingularLandmark { .. })
        ));
    }
}
