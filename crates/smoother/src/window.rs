//! The sliding window: frame states with first-estimate linearization points, landmarks hosted
//! in keyframes, unassociated tracks, and the column order of the optimization problem.

use factors::InvDistLandmark;
use geometry::{SE3, SO3};
use imu::NavState;
use nalgebra::{SVector, Vector2, Vector3};
use sqrt::SqrtScalar;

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
    pub fn set_window<S: SqrtScalar>(&mut self, frames: &Frames<S>, full_dim: usize) {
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

/// An ordered map on a sorted vector: the window's frames, landmarks and tracks. Keys arrive
/// in increasing order (time stamps, front-end ids), so inserts append; lookups are binary
/// searches; iteration is in key order like a `BTreeMap`'s (so reductions over it are
/// deterministic). Unlike a B-tree it keeps its capacity, so a full window allocates nothing.
#[derive(Clone, Debug)]
pub struct SortedMap<K, V> {
    v: Vec<(K, V)>,
}

impl<K, V> Default for SortedMap<K, V> {
    fn default() -> Self {
        Self { v: Vec::new() }
    }
}

impl<K: Ord + Copy, V> SortedMap<K, V> {
    /// An empty map.
    pub fn new() -> Self {
        Self::default()
    }
    fn find(&self, k: &K) -> Result<usize, usize> {
        self.v.binary_search_by(|(a, _)| a.cmp(k))
    }
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.v.len()
    }
    /// No entries.
    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }
    /// The value of `k`.
    pub fn get(&self, k: &K) -> Option<&V> {
        self.find(k).ok().map(|i| &self.v[i].1)
    }
    /// The value of `k`, mutable.
    pub fn get_mut(&mut self, k: &K) -> Option<&mut V> {
        self.find(k).ok().map(|i| &mut self.v[i].1)
    }
    /// `k` is present.
    pub fn contains_key(&self, k: &K) -> bool {
        self.find(k).is_ok()
    }
    /// Inserts or replaces; returns the old value.
    pub fn insert(&mut self, k: K, val: V) -> Option<V> {
        match self.find(&k) {
            Ok(i) => Some(std::mem::replace(&mut self.v[i].1, val)),
            Err(i) => {
                self.v.insert(i, (k, val));
                None
            }
        }
    }
    /// Removes `k`; returns its value.
    pub fn remove(&mut self, k: &K) -> Option<V> {
        self.find(k).ok().map(|i| self.v.remove(i).1)
    }
    /// Keeps the entries for which `keep` holds, handing the others to `recycle`.
    pub fn retain_recycle(
        &mut self,
        mut keep: impl FnMut(&K, &mut V) -> bool,
        mut recycle: impl FnMut(V),
    ) {
        for (_, val) in self.v.extract_if(.., |(k, val)| !keep(k, val)) {
            recycle(val);
        }
    }
    /// Keeps the entries for which `keep` holds.
    pub fn retain(&mut self, keep: impl FnMut(&K, &mut V) -> bool) {
        self.retain_recycle(keep, drop);
    }
    /// Entries in key order.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = (&K, &V)> + ExactSizeIterator {
        self.v.iter().map(|(k, v)| (k, v))
    }
    /// Entries in key order, values mutable.
    pub fn iter_mut(&mut self) -> impl DoubleEndedIterator<Item = (&K, &mut V)> {
        self.v.iter_mut().map(|(k, v)| (&*k, v))
    }
    /// Keys in order.
    pub fn keys(&self) -> impl DoubleEndedIterator<Item = &K> + ExactSizeIterator {
        self.v.iter().map(|(k, _)| k)
    }
    /// Values in key order.
    pub fn values(&self) -> impl DoubleEndedIterator<Item = &V> + ExactSizeIterator {
        self.v.iter().map(|(_, v)| v)
    }
    /// Values in key order, mutable.
    pub fn values_mut(&mut self) -> impl DoubleEndedIterator<Item = &mut V> {
        self.v.iter_mut().map(|(_, v)| v)
    }
}

impl<K: Ord + Copy, V> std::ops::Index<&K> for SortedMap<K, V> {
    type Output = V;
    fn index(&self, k: &K) -> &V {
        self.get(k).expect("key present in the window map")
    }
}

/// The window's frames by time stamp.
pub type Frames<S> = SortedMap<i64, Frame<S>>;

/// Observation vectors the pool's free list holds before it grows.
pub const POOL_FREE: usize = 4096;
/// Observation vectors a new pool has ready.
pub const POOL_FILLED: usize = 1024;

/// A pool of observation vectors (capacity for a whole window's observations of one landmark),
/// recycled from dropped tracks and landmarks so new ones allocate nothing once warm.
#[derive(Debug, Default)]
pub struct ObsPool<S: SqrtScalar> {
    free: Vec<Vec<Obs<S>>>,
    cap: usize,
}

impl<S: SqrtScalar> ObsPool<S> {
    /// A pool whose vectors hold `cap` observations, [`POOL_FILLED`] of them made now (the
    /// tracks and landmarks alive at once on the simulated and rendered sequences stay below
    /// that), with room for [`POOL_FREE`] returned ones before the free list grows.
    pub fn new(cap: usize) -> Self {
        let mut free = Vec::with_capacity(POOL_FREE);
        free.extend((0..POOL_FILLED).map(|_| Vec::with_capacity(cap)));
        Self { free, cap }
    }
    /// An empty vector.
    pub fn take(&mut self) -> Vec<Obs<S>> {
        self.free
            .pop()
            .unwrap_or_else(|| Vec::with_capacity(self.cap))
    }
    /// Returns a vector to the pool.
    pub fn give(&mut self, mut v: Vec<Obs<S>>) {
        v.clear();
        self.free.push(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn sorted_map_behaves_like_a_btree_map() {
        let mut m = SortedMap::new();
        let mut b = BTreeMap::new();
        // inserts out of order, replacements, removals, retain: same contents and order
        for (i, k) in [5u64, 1, 9, 3, 7, 3, 11, 0].iter().enumerate() {
            assert_eq!(m.insert(*k, i), b.insert(*k, i));
        }
        assert_eq!(m.remove(&9), b.remove(&9));
        assert_eq!(m.remove(&42), b.remove(&42));
        m.retain(|k, v| {
            *v += 1;
            k % 2 == 1
        });
        b.retain(|k, v| {
            *v += 1;
            k % 2 == 1
        });
        let got: Vec<(u64, usize)> = m.iter().map(|(k, v)| (*k, *v)).collect();
        let want: Vec<(u64, usize)> = b.iter().map(|(k, v)| (*k, *v)).collect();
        assert_eq!(got, want);
        assert_eq!(m.len(), b.len());
        assert_eq!(m[&5], b[&5]);
        assert_eq!(m.keys().next_back(), b.keys().next_back());
        assert!(m.contains_key(&7) && !m.contains_key(&0));
        let mut gone = Vec::new();
        m.retain_recycle(|k, _| *k > 3, |v| gone.push(v));
        assert_eq!(gone, vec![b[&1], b[&3]]);
    }
}
