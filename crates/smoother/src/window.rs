//! The sliding window: frame states with first-estimate linearization points, landmarks hosted
//! in keyframes, unassociated tracks, and the column order of the optimization problem.

use factors::InvDistLandmark;
use geometry::{SE3, SO3};
use imu::NavState;
use nalgebra::{SVector, Vector2, Vector3};
use sqrt::SqrtScalar;
use std::collections::BTreeMap;

/// Dimension of a frame whose velocity and biases are still in the window (VIO).
pub const FULL_DIM: usize = 15;
/// Dimension of a pose.
pub const POSE_DIM: usize = 6;

/// One frame in the window.
#[derive(Clone, Debug)]
pub struct Frame<S: SqrtScalar> {
    /// Current estimate (for a linearized frame: `lin ⊞ delta`).
    pub state: NavState<S>,
    /// First-estimate linearization point, frozen once the frame entered the prior.
    pub lin: Option<NavState<S>>,
    /// Tangent offset of `state` from `lin` (linearized frames only).
    pub delta: SVector<S, 15>,
    /// Velocity and biases still estimated (else a keyframe pose only).
    pub full: bool,
    /// A keyframe (may host landmarks).
    pub is_kf: bool,
    backup: Option<(NavState<S>, SVector<S, 15>)>,
}

impl<S: SqrtScalar> Frame<S> {
    /// A new, not yet linearized frame.
    pub fn new(state: NavState<S>, full: bool) -> Self {
        Self {
            state,
            lin: None,
            delta: SVector::zeros(),
            full,
            is_kf: false,
            backup: None,
        }
    }
    /// The state Jacobians are evaluated at (FEJ).
    pub fn jac_state(&self) -> &NavState<S> {
        self.lin.as_ref().unwrap_or(&self.state)
    }
    /// Applies an increment of `dim` entries (the pose first).
    pub fn apply(&mut self, inc: &[S]) {
        let mut d = SVector::<S, 15>::zeros();
        for (i, v) in inc.iter().enumerate() {
            d[i] = *v;
        }
        match &self.lin {
            Some(lin) => {
                self.delta += d;
                self.state = NavState {
                    t_ns: self.state.t_ns,
                    ..lin.boxplus(&self.delta)
                };
            }
            None => self.state = self.state.boxplus(&d),
        }
    }
    /// Freezes the linearization point at the current estimate (no-op if frozen).
    pub fn set_linearized(&mut self) {
        if self.lin.is_none() {
            self.lin = Some(self.state);
            self.delta = SVector::zeros();
        }
    }
    /// Saves the estimate (LM backup).
    pub fn backup(&mut self) {
        self.backup = Some((self.state, self.delta));
    }
    /// Restores the estimate saved by [`backup`](Self::backup).
    pub fn restore(&mut self) {
        if let Some((s, d)) = self.backup {
            self.state = s;
            self.delta = d;
        }
    }
}

/// An observation of a landmark: frame time, camera, pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obs<S: SqrtScalar> {
    /// Frame time, ns.
    pub t_ns: i64,
    /// Camera index.
    pub cam: usize,
    /// Distorted pixel.
    pub uv: Vector2<S>,
}

/// A landmark hosted in a keyframe camera.
#[derive(Clone, Debug)]
pub struct Landmark<S: SqrtScalar> {
    /// Host frame time and camera.
    pub host: (i64, usize),
    /// Bearing and inverse distance in the host camera.
    pub lm: InvDistLandmark<S>,
    /// Observations (the host observation included), in insertion order.
    pub obs: Vec<Obs<S>>,
    backup: Option<InvDistLandmark<S>>,
}

impl<S: SqrtScalar> Landmark<S> {
    /// A new landmark.
    pub fn new(host: (i64, usize), lm: InvDistLandmark<S>, obs: Vec<Obs<S>>) -> Self {
        Self {
            host,
            lm,
            obs,
            backup: None,
        }
    }
    /// Applies a landmark increment `[δa, δρ]` (ρ clamped at 0 as Basalt).
    pub fn apply(&mut self, d: &Vector3<S>) {
        self.lm.dir += Vector2::new(d[0], d[1]);
        let r = self.lm.inv_dist + d[2];
        self.lm.inv_dist = if r > S::zero() { r } else { S::zero() };
    }
    /// Saves the estimate.
    pub fn backup(&mut self) {
        self.backup = Some(self.lm);
    }
    /// Restores the saved estimate.
    pub fn restore(&mut self) {
        if let Some(l) = self.backup {
            self.lm = l;
        }
    }
}

/// One frame's place in the problem's columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slot {
    /// Frame time, ns.
    pub t_ns: i64,
    /// First column.
    pub offset: usize,
    /// Number of columns (6 or 15).
    pub dim: usize,
}

/// Column order of all frames (ascending time: keyframe poses first, then full states).
#[derive(Clone, Debug, Default)]
pub struct Order {
    /// Slots in column order.
    pub slots: Vec<Slot>,
    /// Total number of columns.
    pub n: usize,
}

impl Order {
    /// Rebuilds this order from `frames` (pose-only frames are 6 columns, full frames
    /// `full_dim`), reusing its buffer.
    pub fn set_window<S: SqrtScalar>(&mut self, frames: &BTreeMap<i64, Frame<S>>, full_dim: usize) {
        self.set(
            frames
                .iter()
                .map(|(&t, f)| (t, if f.full { full_dim } else { POSE_DIM })),
        );
    }
    /// Rebuilds this order from `(t_ns, dim)` in column order, reusing its buffer.
    pub fn set(&mut self, frames: impl IntoIterator<Item = (i64, usize)>) {
        self.slots.clear();
        self.n = 0;
        for (t_ns, dim) in frames {
            self.slots.push(Slot {
                t_ns,
                offset: self.n,
                dim,
            });
            self.n += dim;
        }
    }
    /// The index of frame `t_ns`'s slot.
    pub fn index(&self, t_ns: i64) -> Option<usize> {
        self.slots.binary_search_by_key(&t_ns, |s| s.t_ns).ok()
    }
    /// The slot of frame `t_ns`.
    pub fn slot(&self, t_ns: i64) -> Option<&Slot> {
        self.slots
            .binary_search_by_key(&t_ns, |s| s.t_ns)
            .ok()
            .map(|i| &self.slots[i])
    }
}

/// The gauge-fixing prior of the optimization (not part of the marginalization prior, so that
/// the prior's gauge freedom can be diagnosed as in seed 001 §5.2): position and yaw (VIO) or
/// the whole pose (VO) of one frame, pinned at the value it had when the prior was attached.
#[derive(Clone, Debug)]
pub struct GaugePrior<S: SqrtScalar> {
    /// The frame it holds.
    pub t_ns: i64,
    /// Pinned pose.
    pub pose: SE3<S>,
    /// √weight.
    pub sqrt_w: S,
    /// Six rows (VO) instead of four (VIO: position + yaw).
    pub full_pose: bool,
}

impl<S: SqrtScalar> GaugePrior<S> {
    /// Rows (4 or 6), their Jacobian w.r.t. the frame's `[δp, δφ]` (row-major, 6 columns), and
    /// the residual, at pose `t`.
    pub fn linearize(&self, t: &SE3<S>) -> (usize, [[S; 6]; 6], [S; 6]) {
        let w = self.sqrt_w;
        let dphi = (t.r * self.pose.r.inverse()).log();
        let jl_inv = SO3::left_jacobian_inv(&dphi);
        let mut j = [[S::zero(); 6]; 6];
        let mut r = [S::zero(); 6];
        for i in 0..3 {
            j[i][i] = w;
            r[i] = w * (t.t[i] - self.pose.t[i]);
        }
        if self.full_pose {
            for i in 0..3 {
                for c in 0..3 {
                    j[3 + i][3 + c] = w * jl_inv[(i, c)];
                }
                r[3 + i] = w * dphi[i];
            }
            (6, j, r)
        } else {
            for c in 0..3 {
                j[3][3 + c] = w * jl_inv[(2, c)];
            }
            r[3] = w * dphi[2];
            (4, j, r)
        }
    }
}
