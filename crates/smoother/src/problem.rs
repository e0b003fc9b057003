//! Linearization of the window: landmark blocks (behind the `LandmarkLinearization` seam),
//! dense pose factors (IMU, bias random walk, gauge prior) and the marginalization prior; the
//! cost of the current estimate.

use crate::window::{Frame, GaugePrior, Landmark, Obs, Order, POSE_DIM};
use camera::Camera;
use factors::{Loss, reproject_inv_dist};
use faer::Mat;
use faer::dyn_stack::{MemBuffer, MemStack};
use geometry::SE3;
use imu::{BiasResidual, ImuNoise, NavState, Preintegration};
use nalgebra::{SMatrix, Vector3};
use sqrt::SqrtScalar;
use sqrt::linearization::LandmarkLinearization;
use std::collections::BTreeMap;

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

impl<S: SqrtScalar> PoseFactor<S> {
    /// `½‖r‖²` in f64.
    pub fn cost(&self) -> f64 {
        0.5 * self.r.iter().map(|v| v.f64() * v.f64()).sum::<f64>()
    }
    /// Model cost decrease `−(Jδ)ᵀ(r + ½Jδ)` for the global increment `dx`, in f64.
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
#[allow(clippy::too_many_arguments)]
pub fn imu_factor<S: SqrtScalar>(
    pre: &Preintegration<S>,
    sqrt_info: &SMatrix<S, 9, 9>,
    noise: &ImuNoise,
    gravity: &Vector3<S>,
    fi: &Frame<S>,
    fj: &Frame<S>,
    groups: [(usize, usize); 2],
) -> Result<PoseFactor<S>, imu::ImuError> {
    let lin = pre.linearize(fi.jac_state(), fj.jac_state(), gravity);
    let r9 = pre.residual(&fi.state, &fj.state, gravity);
    let bias = BiasResidual::new(&fi.state, &fj.state, noise)?;
    let mut j = Mat::<S>::zeros(15, 30);
    let mut r = vec![S::zero(); 15];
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
    Ok(PoseFactor {
        groups: groups.to_vec(),
        frames: vec![(fi.state.t_ns, 0), (fj.state.t_ns, 0)],
        j,
        r,
    })
}

/// The gauge prior as a pose factor on its frame's 6 pose columns.
pub fn gauge_factor<S: SqrtScalar>(
    g: &GaugePrior<S>,
    f: &Frame<S>,
    offset: usize,
) -> PoseFactor<S> {
    let (rows, jj, rr) = g.linearize(&f.state.t_w_i);
    let mut j = Mat::<S>::zeros(rows, POSE_DIM);
    for a in 0..rows {
        for c in 0..POSE_DIM {
            j[(a, c)] = jj[a][c];
        }
    }
    PoseFactor {
        groups: vec![(offset, POSE_DIM)],
        frames: vec![(g.t_ns, 0)],
        j,
        r: rr[..rows].to_vec(),
    }
}

/// One observation's reprojection at the current estimate with pose Jacobians at the first
/// estimates: `(r, d_host, d_target, d_lm)`, or `None` if it does not project.
#[allow(clippy::type_complexity)]
fn obs_jacobians<S: SqrtScalar>(
    lmk: &Landmark<S>,
    o: &Obs<S>,
    frames: &BTreeMap<i64, Frame<S>>,
    rig: &CamRig<S>,
) -> Option<(
    nalgebra::Vector2<S>,
    SMatrix<S, 2, 6>,
    SMatrix<S, 2, 6>,
    SMatrix<S, 2, 3>,
    bool,
)> {
    let fh = frames.get(&lmk.host.0)?;
    let ft = frames.get(&o.t_ns)?;
    let same = o.t_ns == lmk.host.0;
    let (ch, ct) = (lmk.host.1, o.cam);
    let cur = reproject_inv_dist(
        &lmk.lm,
        &fh.state.t_w_i,
        &ft.state.t_w_i,
        &rig.t_i_c[ch],
        &rig.t_i_c[ct],
        &rig.cams[ct],
        &o.uv,
        same,
    )?;
    if cur.p_t.z <= S::zero() {
        return None;
    }
    let (dh, dt) = if !same && (fh.lin.is_some() || ft.lin.is_some()) {
        let l = reproject_inv_dist(
            &lmk.lm,
            &fh.jac_state().t_w_i,
            &ft.jac_state().t_w_i,
            &rig.t_i_c[ch],
            &rig.t_i_c[ct],
            &rig.cams[ct],
            &o.uv,
            same,
        )?;
        (l.d_host, l.d_target)
    } else {
        (cur.d_host, cur.d_target)
    };
    Some((cur.r, dh, dt, cur.d_lm, same))
}

/// Robust reprojection cost of a landmark at the current estimate (invalid observations cost
/// nothing; they are removed by the outlier step).
pub fn landmark_cost<S: SqrtScalar>(
    lmk: &Landmark<S>,
    frames: &BTreeMap<i64, Frame<S>>,
    rig: &CamRig<S>,
    w: &VisionWeights,
) -> f64 {
    let Some(fh) = frames.get(&lmk.host.0) else {
        return 0.0;
    };
    let mut e = 0.0;
    for o in &lmk.obs {
        let Some(ft) = frames.get(&o.t_ns) else {
            continue;
        };
        if let Some(p) = reproject_inv_dist(
            &lmk.lm,
            &fh.state.t_w_i,
            &ft.state.t_w_i,
            &rig.t_i_c[lmk.host.1],
            &rig.t_i_c[o.cam],
            &rig.cams[o.cam],
            &o.uv,
            true,
        ) && p.p_t.z > S::zero()
        {
            e += w.cost(p.r.norm().f64());
        }
    }
    e
}

/// Fills and factors `blk` for landmark `lmk` over the frames in `order` (observations in
/// frames outside `order`, or that do not project, are left out). Returns the robust cost of
/// the block, or `None` when fewer than two observations remain.
pub fn fill_block<S: SqrtScalar, B: LandmarkLinearization<S>>(
    blk: &mut B,
    lmk: &Landmark<S>,
    frames: &BTreeMap<i64, Frame<S>>,
    order: &Order,
    rig: &CamRig<S>,
    w: &VisionWeights,
    scratch: &mut Scratch,
) -> Option<f64> {
    order.slot(lmk.host.0)?;
    // observations that project, with their Jacobians
    let mut rows = Vec::with_capacity(lmk.obs.len());
    for o in &lmk.obs {
        if order.slot(o.t_ns).is_none() {
            continue;
        }
        if let Some(j) = obs_jacobians(lmk, o, frames, rig) {
            rows.push((o.t_ns, j));
        }
    }
    if rows.len() < 2 {
        return None;
    }
    // pose slots: distinct frames, ascending time (ascending column offsets)
    let mut times: Vec<i64> = rows.iter().map(|(t, _)| *t).collect();
    times.push(lmk.host.0);
    times.sort_unstable();
    times.dedup();
    let offsets: Vec<usize> = times
        .iter()
        .map(|t| order.slot(*t).unwrap().offset)
        .collect();
    let slot_of = |t: i64| times.binary_search(&t).unwrap();
    let hs = slot_of(lmk.host.0);
    let b = blk.block_mut();
    b.reset(rows.len(), &offsets).ok()?;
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

/// Factorization scratch of one worker, grown to the largest landmark seen (then reused).
pub struct Scratch {
    buf: MemBuffer,
    cap_obs: usize,
    /// Time spent in `factor` (landmark elimination) since the last reset, s.
    pub factor_s: f64,
}

impl Default for Scratch {
    fn default() -> Self {
        Self {
            buf: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            cap_obs: 0,
            factor_s: 0.0,
        }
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
    /// The stacked `x ⊟ x⁰` of its frames.
    pub fn delta(&self, frames: &BTreeMap<i64, Frame<S>>) -> Vec<S> {
        let mut d = Vec::with_capacity(self.n());
        for &(t, dim) in &self.frames {
            let f = &frames[&t];
            d.extend(f.delta.iter().take(dim).copied());
        }
        d
    }
    /// Cost at the current estimate, f64.
    pub fn cost(&self, frames: &BTreeMap<i64, Frame<S>>) -> f64 {
        let d = self.delta(frames);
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
    frames: &BTreeMap<i64, Frame<S>>,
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
