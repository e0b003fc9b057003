//! Linearization of the window: landmark blocks (behind the `LandmarkLinearization` seam),
//! dense pose factors (IMU, bias random walk, gauge prior) and the marginalization prior; the
//! cost of the current estimate.

use crate::window::{Frame, Frames, GaugePrior, Landmark, Obs, Order, POSE_DIM};
use camera::Camera;
use factors::{
    InvDistPair, Loss, reproject_inv_dist_pair, reproject_inv_dist_pair_fej,
    reproject_inv_dist_pair_residual,
};
use faer::Mat;
use faer::dyn_stack::{MemBuffer, MemStack};
use geometry::SE3;
use imu::{BiasResidual, ImuNoise, NavState, Preintegration};
use nalgebra::{SMatrix, Vector3};
use sqrt::SqrtScalar;
use sqrt::linearization::LandmarkLinearization;

/// Fixed camera calibration in the run precision.
#[derive(Clone, Debug)]
pub struct CamRig<S: SqrtScalar> {
    /// Camera models.
    pub cams: Vec<Camera<S>>,
    /// `T_i_c` per camera.
    pub t_i_c: Vec<SE3<S>>,
}

/// Measurement weighting of reprojections.
#[derive(Clone, Copy, Debug)]
pub struct VisionWeights {
    /// Pixel σ.
    pub sigma: f64,
    /// Huber threshold on the pixel residual norm.
    pub huber: f64,
}

impl VisionWeights {
    /// Robust cost of a pixel residual norm, in σ units (½‖r‖²/σ² below the threshold).
    pub fn cost(&self, n: f64) -> f64 {
        Loss::Huber(self.huber).cost(n) / (self.sigma * self.sigma)
    }
    /// Row scale `√w/σ` for a pixel residual norm.
    pub fn scale(&self, n: f64) -> f64 {
        Loss::Huber(self.huber).weight(n).sqrt() / self.sigma
    }
}

/// A dense factor on a few frames: rows `j·δ + r` over column groups `(offset, width)`.
#[derive(Clone, Debug)]
pub struct PoseFactor<S: SqrtScalar> {
    /// Column groups in the problem.
    pub groups: Vec<(usize, usize)>,
    /// Frames of the groups (for the marginalization column map) and the frame-local first
    /// column of each group.
    pub frames: Vec<(i64, usize)>,
    /// `rows × Σ widths`.
    pub j: Mat<S>,
    /// Residual.
    pub r: Vec<S>,
}

impl<S: SqrtScalar> Default for PoseFactor<S> {
    fn default() -> Self {
        Self {
            groups: Vec::new(),
            frames: Vec::new(),
            j: Mat::zeros(0, 0),
            r: Vec::new(),
        }
    }
}

impl<S: SqrtScalar> PoseFactor<S> {
    /// Zeroes the factor as `rows × cols` with no groups, reusing its buffers.
    pub fn reset(&mut self, rows: usize, cols: usize) {
        sqrt::util::resize_zeroed(&mut self.j, rows, cols);
        self.r.clear();
        self.r.resize(rows, S::zero());
        self.groups.clear();
        self.frames.clear();
    }
    /// `½‖r‖²` in f64.
    pub fn cost(&self) -> f64 {
        0.5 * self.r.iter().map(|v| v.f64() * v.f64()).sum::<f64>()
    }
    /// Model cost decrease `−(Jδ)ᵀ(r + ½Jδ)` for the global increment `dx`, in f64 (tests; the
    /// optimizer takes it from the RCS).
    #[cfg(test)]
    pub fn model_decrease(&self, dx: &[S]) -> f64 {
        let mut dec = 0.0;
        for i in 0..self.j.nrows() {
            let mut q = 0.0;
            let mut c = 0;
            for &(o, w) in &self.groups {
                for k in 0..w {
                    q += self.j[(i, c + k)].f64() * dx[o + k].f64();
                }
                c += w;
            }
            dec -= q * (self.r[i].f64() + 0.5 * q);
        }
        dec
    }
}

/// The IMU factor between full states `i` and `j`: 9 preintegration rows weighted by the
/// square-root information and 6 bias random-walk rows, Jacobians at the first estimates.
/// Written into `out`, whose buffers are reused.
#[allow(clippy::too_many_arguments)]
pub fn imu_factor_into<S: SqrtScalar>(
    out: &mut PoseFactor<S>,
    pre: &Preintegration<S>,
    sqrt_info: &SMatrix<S, 9, 9>,
    noise: &ImuNoise,
    gravity: &Vector3<S>,
    fi: &Frame<S>,
    fj: &Frame<S>,
    groups: [(usize, usize); 2],
) -> Result<(), imu::ImuError> {
    let lin = pre.linearize(fi.jac_state(), fj.jac_state(), gravity);
    let r9 = pre.residual(&fi.state, &fj.state, gravity);
    let bias = BiasResidual::new(&fi.state, &fj.state, noise)?;
    out.reset(15, 30);
    let PoseFactor {
        groups: g,
        frames,
        j,
        r,
    } = out;
    let lr = sqrt_info * r9;
    let ldi = sqrt_info * lin.d_i;
    let ldj = sqrt_info * lin.d_j;
    for a in 0..9 {
        r[a] = lr[a];
        for c in 0..15 {
            j[(a, c)] = ldi[(a, c)];
        }
        for c in 0..9 {
            j[(a, 15 + c)] = ldj[(a, c)];
        }
    }
    let wr = bias.weighted();
    for a in 0..6 {
        r[9 + a] = wr[a];
        j[(9 + a, 9 + a)] = -bias.sqrt_info_diag[a];
        j[(9 + a, 15 + 9 + a)] = bias.sqrt_info_diag[a];
    }
    g.extend_from_slice(&groups);
    frames.extend_from_slice(&[(fi.state.t_ns, 0), (fj.state.t_ns, 0)]);
    Ok(())
}

/// The gauge prior as a pose factor on its frame's 6 pose columns, written into `out`.
pub fn gauge_factor_into<S: SqrtScalar>(
    out: &mut PoseFactor<S>,
    g: &GaugePrior<S>,
    f: &Frame<S>,
    offset: usize,
) {
    let (rows, jj, rr) = g.linearize(&f.state.t_w_i);
    out.reset(rows, POSE_DIM);
    for (a, (row, r)) in jj.iter().zip(rr).take(rows).enumerate() {
        for (c, v) in row.iter().enumerate() {
            out.j[(a, c)] = *v;
        }
        out.r[a] = r;
    }
    out.groups.push((offset, POSE_DIM));
    out.frames.push((g.t_ns, 0));
}

/// The next reusable factor of a pool whose first `*used` entries are taken.
pub fn next_factor<'a, S: SqrtScalar>(
    pool: &'a mut Vec<PoseFactor<S>>,
    used: &mut usize,
) -> &'a mut PoseFactor<S> {
    if pool.len() == *used {
        pool.push(PoseFactor::default());
    }
    *used += 1;
    &mut pool[*used - 1]
}

/// One observation's `(r, d_host, d_target, d_lm, same frame)`.
type ObsJacobians<S> = (
    nalgebra::Vector2<S>,
    SMatrix<S, 2, 6>,
    SMatrix<S, 2, 6>,
    SMatrix<S, 2, 3>,
    bool,
);

/// One observation's reprojection at the current estimate with pose Jacobians at the first
/// estimates: `(r, d_host, d_target, d_lm)`, or `None` if it does not project. `hs`, `ts`:
/// the host and target slot indices of the cached pairs.
fn obs_jacobians<S: SqrtScalar>(
    lmk: &Landmark<S>,
    o: &Obs<S>,
    (hs, ts): (usize, usize),
    pairs: &PairCache<S>,
    rig: &CamRig<S>,
) -> Option<ObsJacobians<S>> {
    let same = o.t_ns == lmk.host.0;
    let (cur_pair, lin_pair) = pairs.get(hs, ts, lmk.host.1, o.cam);
    let fej = !same && lin_pair.is_some();
    let cam = &rig.cams[o.cam];
    let cur = match lin_pair {
        // pose Jacobians with the geometry at the first estimates (Basalt's FEJ)
        Some(lp) if fej => reproject_inv_dist_pair_fej(&lmk.lm, cur_pair, lp, cam, &o.uv)?,
        _ => reproject_inv_dist_pair(&lmk.lm, cur_pair, cam, &o.uv, !same)?,
    };
    if cur.p_t.z <= S::zero() {
        return None;
    }
    Some((cur.r, cur.d_host, cur.d_target, cur.d_lm, same))
}

/// The host–target pair parts of every reprojection in the window ([`InvDistPair`]), at the
/// current estimate and, where a frame has one, at the first estimates: computed once per
/// pair in use and rebuild, indexed by `(host slot, target slot, host cam, target cam)`;
/// stamped, so a rebuild touches only the pairs in use and allocates nothing once warm.
pub struct PairCache<S: SqrtScalar> {
    nslots: usize,
    ncam: usize,
    stamp_now: u32,
    stamp: Vec<u32>,
    cur: Vec<InvDistPair<S>>,
    lin: Vec<Option<InvDistPair<S>>>,
}

impl<S: SqrtScalar> Default for PairCache<S> {
    fn default() -> Self {
        Self {
            nslots: 0,
            ncam: 0,
            stamp_now: 0,
            stamp: Vec::new(),
            cur: Vec::new(),
            lin: Vec::new(),
        }
    }
}

impl<S: SqrtScalar> PairCache<S> {
    fn idx(&self, hs: usize, ts: usize, ch: usize, ct: usize) -> usize {
        ((hs * self.nslots + ts) * self.ncam + ch) * self.ncam + ct
    }

    /// Recomputes the pairs the landmarks' observations use over the frames of `order`.
    pub fn rebuild<'a>(
        &mut self,
        order: &Order,
        frames: &Frames<S>,
        landmarks: impl IntoIterator<Item = &'a Landmark<S>>,
        rig: &CamRig<S>,
    ) where
        S: 'a,
    {
        self.stamp_now = self.stamp_now.wrapping_add(1);
        if self.stamp_now == 0 {
            self.stamp.fill(0);
            self.stamp_now = 1;
        }
        self.nslots = order.slots.len();
        self.ncam = rig.cams.len();
        let size = self.nslots * self.nslots * self.ncam * self.ncam;
        if self.stamp.len() < size {
            self.stamp.resize(size, 0);
            self.cur.resize(size, InvDistPair::default());
            self.lin.resize(size, None);
        }
        for l in landmarks {
            let Some(hs) = order.index(l.host.0) else {
                continue;
            };
            let fh = &frames[&l.host.0];
            for o in &l.obs {
                let Some(ts) = order.index(o.t_ns) else {
                    continue;
                };
                let i = self.idx(hs, ts, l.host.1, o.cam);
                if self.stamp[i] == self.stamp_now {
                    continue;
                }
                self.stamp[i] = self.stamp_now;
                let ft = &frames[&o.t_ns];
                let (eh, et) = (&rig.t_i_c[l.host.1], &rig.t_i_c[o.cam]);
                self.cur[i] = InvDistPair::new(&fh.state.t_w_i, &ft.state.t_w_i, eh, et);
                self.lin[i] = (fh.lin.is_some() || ft.lin.is_some()).then(|| {
                    InvDistPair::new(&fh.jac_state().t_w_i, &ft.jac_state().t_w_i, eh, et)
                });
            }
        }
    }

    /// The pair at the current estimate and, if either frame has one, at the first estimates.
    pub fn get(
        &self,
        hs: usize,
        ts: usize,
        ch: usize,
        ct: usize,
    ) -> (&InvDistPair<S>, Option<&InvDistPair<S>>) {
        let i = self.idx(hs, ts, ch, ct);
        debug_assert_eq!(self.stamp[i], self.stamp_now, "pair not rebuilt");
        (&self.cur[i], self.lin[i].as_ref())
    }
}

/// Robust reprojection cost of a landmark at the current estimate (invalid observations cost
/// nothing; they are removed by the outlier step).
pub fn landmark_cost<S: SqrtScalar>(
    lmk: &Landmark<S>,
    order: &Order,
    pairs: &PairCache<S>,
    rig: &CamRig<S>,
    w: &VisionWeights,
) -> f64 {
    let Some(hs) = order.index(lmk.host.0) else {
        return 0.0;
    };
    let mut e = 0.0;
    for o in &lmk.obs {
        let Some(ts) = order.index(o.t_ns) else {
            continue;
        };
        let (pair, _) = pairs.get(hs, ts, lmk.host.1, o.cam);
        if let Some((r, p_t)) =
            reproject_inv_dist_pair_residual(&lmk.lm, pair, &rig.cams[o.cam], &o.uv)
            && p_t.z > S::zero()
        {
            e += w.cost(r.norm().f64());
        }
    }
    e
}

/// Fills and factors `blk` for landmark `lmk` over the frames in `order` (observations in
/// frames outside `order`, or that do not project, are left out), with the host–target pairs
/// of `pairs` (rebuilt over `order`). Returns the robust cost of
/// the block, or `None` when fewer than two observations remain.
pub fn fill_block<S: SqrtScalar, B: LandmarkLinearization<S>>(
    blk: &mut B,
    lmk: &Landmark<S>,
    order: &Order,
    pairs: &PairCache<S>,
    rig: &CamRig<S>,
    w: &VisionWeights,
    scratch: &mut Scratch<S>,
) -> Option<f64> {
    let hslot = order.index(lmk.host.0)?;
    let Scratch {
        rows,
        times,
        offsets,
        ..
    } = scratch;
    // observations that project, with their Jacobians
    rows.clear();
    for o in &lmk.obs {
        let Some(tslot) = order.index(o.t_ns) else {
            continue;
        };
        if let Some(j) = obs_jacobians(lmk, o, (hslot, tslot), pairs, rig) {
            rows.push((o.t_ns, j));
        }
    }
    if rows.len() < 2 {
        return None;
    }
    // pose slots: distinct frames, ascending time (ascending column offsets)
    times.clear();
    times.extend(rows.iter().map(|(t, _)| *t));
    times.push(lmk.host.0);
    times.sort_unstable();
    times.dedup();
    offsets.clear();
    offsets.extend(times.iter().map(|t| order.slot(*t).unwrap().offset));
    let times = &*times;
    let slot_of = |t: i64| times.binary_search(&t).unwrap();
    let hs = slot_of(lmk.host.0);
    let b = blk.block_mut();
    b.reset(rows.len(), offsets).ok()?;
    let mut cost = 0.0;
    for (i, (t, (r, dh, dt, dl, same))) in rows.iter().enumerate() {
        let n = r.norm().f64();
        cost += w.cost(n);
        if !same {
            b.add_pose_jacobian(i, hs, dh);
            b.add_pose_jacobian(i, slot_of(*t), dt);
        }
        b.set_landmark_jacobian(i, dl);
        b.set_residual(i, r);
        b.scale_observation(i, S::c(w.scale(n)));
    }
    if scratch.cap_obs < rows.len() {
        scratch.cap_obs = rows.len().next_power_of_two().max(64);
        scratch.buf = MemBuffer::new(B::factor_scratch(scratch.cap_obs));
    }
    let t0 = std::time::Instant::now();
    let ok = blk.factor(MemStack::new(&mut scratch.buf)).is_ok();
    scratch.factor_s += t0.elapsed().as_secs_f64();
    ok.then_some(cost)
}

/// Scratch of one worker, grown to the largest landmark seen (then reused): the observation
/// rows, pose slots and the factorization's stack.
pub struct Scratch<S: SqrtScalar> {
    rows: Vec<(i64, ObsJacobians<S>)>,
    times: Vec<i64>,
    offsets: Vec<usize>,
    buf: MemBuffer,
    cap_obs: usize,
    /// Time spent in `factor` (landmark elimination) since the last reset, s.
    pub factor_s: f64,
}

impl<S: SqrtScalar> Default for Scratch<S> {
    fn default() -> Self {
        Self {
            rows: Vec::new(),
            times: Vec::new(),
            offsets: Vec::new(),
            buf: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            cap_obs: 0,
            factor_s: 0.0,
        }
    }
}

impl<S: SqrtScalar> Scratch<S> {
    /// Scratch reserved for landmarks of up to `n_obs` observations (the window's frames
    /// times the cameras), so that no landmark of the window grows it.
    pub fn with_capacity(n_obs: usize) -> Self {
        let mut s = Self::default();
        s.rows.reserve(n_obs);
        s.times.reserve(n_obs + 1);
        s.offsets.reserve(n_obs + 1);
        s
    }
}

/// The marginalization prior in one of its two forms, over the leading columns of the order.
#[derive(Clone, Debug)]
pub enum PriorForm<S: SqrtScalar> {
    /// `E = ½‖r + J(x ⊟ x⁰)‖²`.
    Sqrt {
        /// `rank × n`.
        j: Mat<S>,
        /// `rank`.
        r: Vec<S>,
    },
    /// `E = ½δᵀHδ + bᵀδ`.
    Hessian {
        /// `n × n`.
        h: Mat<S>,
        /// `n × 1`.
        b: Mat<S>,
    },
}

/// The prior and the frames its columns belong to.
#[derive(Clone, Debug)]
pub struct Prior<S: SqrtScalar> {
    /// The prior.
    pub form: PriorForm<S>,
    /// `(t_ns, dim)` of its frames in column order.
    pub frames: Vec<(i64, usize)>,
}

impl<S: SqrtScalar> Prior<S> {
    /// Number of columns.
    pub fn n(&self) -> usize {
        self.frames.iter().map(|f| f.1).sum()
    }
    /// The stacked `x ⊟ x⁰` of its frames, into `d` (cleared first).
    pub fn delta_into(&self, frames: &Frames<S>, d: &mut Vec<S>) {
        d.clear();
        for &(t, dim) in &self.frames {
            let f = &frames[&t];
            d.extend(f.delta.iter().take(dim).copied());
        }
    }
    /// Cost at the current estimate, f64 (`d`: a buffer for the stacked offset).
    pub fn cost(&self, frames: &Frames<S>, d: &mut Vec<S>) -> f64 {
        self.delta_into(frames, d);
        let d = &*d;
        match &self.form {
            PriorForm::Sqrt { j, r } => {
                let mut e = 0.0;
                for i in 0..j.nrows() {
                    let mut q = r[i].f64();
                    for (c, dc) in d.iter().enumerate() {
                        q += j[(i, c)].f64() * dc.f64();
                    }
                    e += 0.5 * q * q;
                }
                e
            }
            PriorForm::Hessian { h, b } => {
                let mut e = 0.0;
                for i in 0..d.len() {
                    let mut hd = 0.0;
                    for (c, dc) in d.iter().enumerate() {
                        hd += h[(i, c)].f64() * dc.f64();
                    }
                    e += d[i].f64() * (0.5 * hd + b[(i, 0)].f64());
                }
                e
            }
        }
    }
    /// Checks that its frames are the leading slots of `order`.
    pub fn matches(&self, order: &Order) -> bool {
        self.frames.len() <= order.slots.len()
            && self
                .frames
                .iter()
                .zip(&order.slots)
                .all(|(a, s)| a.0 == s.t_ns && a.1 == s.dim)
    }
}

/// First-order global gauge directions at the prior's linearization points (seed 001 §5.2):
/// translations along x, y, z and rotations about world x, y, z (`δφ = a`, `δp = a × p`,
/// `δv = a × v`), each scaled to unit norm, in the prior's column order.
pub fn gauge_directions<S: SqrtScalar>(
    prior_frames: &[(i64, usize)],
    frames: &Frames<S>,
) -> [Vec<f64>; 6] {
    let mut dirs: [Vec<f64>; 6] = Default::default();
    for (k, d) in dirs.iter_mut().enumerate() {
        for &(t, dim) in prior_frames {
            let f = &frames[&t];
            let s: NavState<f64> = f.jac_state().cast();
            let mut v = [0.0; 15];
            if k < 3 {
                v[k] = 1.0;
            } else {
                let mut a = Vector3::zeros();
                a[k - 3] = 1.0;
                let dp = a.cross(&s.t_w_i.t);
                let dv = a.cross(&s.vel_w);
                for i in 0..3 {
                    v[i] = dp[i];
                    v[3 + i] = a[i];
                    v[6 + i] = dv[i];
                }
            }
            d.extend_from_slice(&v[..dim]);
        }
        // unit norm over the whole state, as seed 001 eq. 27 (‖ε‖ = 1)
        let n = d.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.0 {
            d.iter_mut().for_each(|x| *x /= n);
        }
    }
    dirs
}
