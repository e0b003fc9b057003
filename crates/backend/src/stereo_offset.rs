//! Self-calibration of a rectified stereo pair's disparity offset, from the data alone.
//!
//! A horizontal principal-point error of the second camera adds a constant `e` px to every
//! measured disparity. Stereo VO reads depth from disparity, so `e` biases far points most
//! (KITTI's stock calibration of sequences 00–02: about −1 px, the path 10–15 % too long; see
//! `datasets/kitti/README.md`). The temporal track of a point in the first camera alone gives
//! its depth up to the trajectory's scale `s`, whatever the offset. For rectified cameras
//! (`u₀ − u₁ = f·b / Z` plus the principal points' difference) the measured disparities then
//! follow `d = s · f·b / Z_t + e` over all points and frames, `Z_t` the depth from the temporal
//! triangulation in the estimated trajectory: a line whose intercept is the offset, and whose
//! slope absorbs the scale error the offset caused. Near and far points separate the two.

use camera::{Camera, CameraModelKind};
use geometry::SE3;
use measurement::FeatureFrame;
use nalgebra::{Matrix3, Vector2, Vector3};
use std::collections::HashMap;

/// The fitted disparity model `d = scale · f·b/Z_t + offset_px`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoOffset {
    /// Disparity offset `e`, px: the second camera's principal point is `cx₁ − e`.
    pub offset_px: f64,
    /// Its standard error, px.
    pub sigma_px: f64,
    /// Slope: the trajectory's scale relative to the disparities' corrected one.
    pub scale: f64,
    /// Observations fitted (after the robust weights' cut).
    pub n: usize,
    /// Robust residual scale (1.4826·MAD), px.
    pub residual_px: f64,
}

/// `f·b` and the principal points of a rectified pinhole pair (no distortion, equal focal
/// lengths and rows, second camera displaced along +x of the first without rotation), else
/// `None`: the offset model holds only there.
pub fn rectified_pair(
    cam0: &Camera<f64>,
    cam1: &Camera<f64>,
    t_c0_c1: &SE3<f64>,
) -> Option<RectifiedPair> {
    if cam0.kind() != CameraModelKind::PinholeRadtan
        || cam1.kind() != CameraModelKind::PinholeRadtan
    {
        return None;
    }
    let (p0, p1) = (cam0.params(), cam1.params());
    if p0[4..].iter().chain(&p1[4..]).any(|&k| k != 0.0) {
        return None;
    }
    let same = |a: f64, b: f64| (a - b).abs() <= 1e-6 * a.abs().max(1.0);
    let t = t_c0_c1.t;
    let rot = t_c0_c1.r.log().norm();
    (same(p0[0], p1[0])
        && same(p0[1], p1[1])
        && same(p0[3], p1[3])
        && rot < 1e-6
        && t.x > 0.0
        && t.y.abs() < 1e-6 * t.x
        && t.z.abs() < 1e-6 * t.x)
        .then_some(RectifiedPair {
            f: p0[0],
            fy: p0[1],
            b: t.x,
            c0: [p0[2], p0[3]],
            cx1: p1[2],
        })
}

/// A rectified pinhole pair ([`rectified_pair`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RectifiedPair {
    /// Focal lengths, px.
    pub f: f64,
    /// Vertical focal length, px.
    pub fy: f64,
    /// Baseline, m.
    pub b: f64,
    /// First camera's principal point, px.
    pub c0: [f64; 2],
    /// Second camera's horizontal principal point, px.
    pub cx1: f64,
}

/// Fewest first-camera observations of a track used.
const MIN_OBS: usize = 4;
/// The temporal triangulation must see the point from camera centres this many stereo
/// baselines apart, and under at least [`MIN_ANGLE_RAD`].
const MIN_BASELINES: f64 = 3.0;
const MIN_ANGLE_RAD: f64 = 0.02;

/// Fits the disparity model over `frames` (first camera `cams[0]`, second `cams[1]`) with the
/// first camera's estimated poses `t_w_c0` (by frame time; frames without a pose are skipped).
/// `None` with fewer than 50 usable stereo observations.
pub fn estimate(
    pair: &RectifiedPair,
    frames: &[FeatureFrame],
    t_w_c0: &HashMap<i64, SE3<f64>>,
) -> Option<StereoOffset> {
    // track id → (pose, first-camera pixel, second-camera pixel) per frame
    type Obs = (SE3<f64>, [f64; 2], Option<[f64; 2]>);
    let mut tracks: HashMap<u64, Vec<Obs>> = HashMap::new();
    for fr in frames {
        let Some(pose) = t_w_c0.get(&fr.t_ns) else {
            continue;
        };
        let Some(c0) = fr.cams.first() else {
            continue;
        };
        let c1: HashMap<u64, [f64; 2]> = fr
            .cams
            .get(1)
            .map(|c| c.iter().map(|o| (o.id, o.uv)).collect())
            .unwrap_or_default();
        for o in c0 {
            tracks
                .entry(o.id)
                .or_default()
                .push((*pose, o.uv, c1.get(&o.id).copied()));
        }
    }
    let bearing = |uv: &[f64; 2]| {
        Vector3::new(
            (uv[0] - pair.c0[0]) / pair.f,
            (uv[1] - pair.c0[1]) / pair.fy,
            1.0,
        )
    };
    let fb = pair.f * pair.b;
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for obs in tracks.values() {
        if obs.len() < MIN_OBS || obs.iter().all(|o| o.2.is_none()) {
            continue;
        }
        let Some(p) = triangulate(obs.iter().map(|o| (&o.0, bearing(&o.1))), pair.b) else {
            continue;
        };
        for (pose, uv0, uv1) in obs {
            let Some(uv1) = uv1 else { continue };
            let z = pose.inverse().act(&p).z;
            if z <= 1.0 {
                continue;
            }
            xs.push(fb / z);
            // measured disparity without the principal points' difference
            ys.push((uv0[0] - pair.c0[0]) - (uv1[0] - pair.cx1));
        }
    }
    fit_line_robust(&xs, &ys)
}

/// Least-squares point of the rays `(T_w_c, bearing)` refined by Gauss–Newton on the
/// normalized reprojection error; `None` without enough parallax or in front of a camera.
fn triangulate<'a>(
    obs: impl Iterator<Item = (&'a SE3<f64>, Vector3<f64>)> + Clone,
    baseline: f64,
) -> Option<Vector3<f64>> {
    let mut a = Matrix3::<f64>::zeros();
    let mut rhs = Vector3::<f64>::zeros();
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    let mut rays = Vec::new();
    for (t, b) in obs.clone() {
        let d = t.r.act(&b).normalize();
        let m = Matrix3::identity() - d * d.transpose();
        a += m;
        rhs += m * t.t;
        lo = lo.inf(&t.t);
        hi = hi.sup(&t.t);
        rays.push(d);
    }
    if (hi - lo).norm() < MIN_BASELINES * baseline {
        return None;
    }
    let max_angle = rays
        .iter()
        .flat_map(|a| rays.iter().map(move |b| a.dot(b).clamp(-1.0, 1.0).acos()))
        .fold(0.0, f64::max);
    if max_angle < MIN_ANGLE_RAD {
        return None;
    }
    let mut p = a.lu().solve(&rhs)?;
    for _ in 0..5 {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for (t, b) in obs.clone() {
            let q = t.inverse().act(&p);
            if q.z <= 0.0 {
                return None;
            }
            let r = Vector2::new(q.x / q.z - b.x, q.y / q.z - b.y);
            let dq = nalgebra::Matrix2x3::new(
                1.0 / q.z,
                0.0,
                -q.x / (q.z * q.z),
                0.0,
                1.0 / q.z,
                -q.y / (q.z * q.z),
            );
            let j = dq * t.r.inverse().matrix();
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        p -= jtj.cholesky()?.solve(&jtr);
    }
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// `y = slope·x + intercept` by iteratively reweighted least squares (Huber, 1.345 robust
/// standard deviations); `None` with fewer than 50 points or no spread in `x`.
fn fit_line_robust(xs: &[f64], ys: &[f64]) -> Option<StereoOffset> {
    if xs.len() < 50 {
        return None;
    }
    let mut w = vec![1.0; xs.len()];
    let (mut slope, mut icpt, mut sigma) = (1.0, 0.0, 1.0);
    for _ in 0..20 {
        let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for ((&x, &y), &wi) in xs.iter().zip(ys).zip(&w) {
            sw += wi;
            sx += wi * x;
            sy += wi * y;
            sxx += wi * x * x;
            sxy += wi * x * y;
        }
        let det = sw * sxx - sx * sx;
        if det <= 1e-12 * sw * sxx {
            return None;
        }
        slope = (sw * sxy - sx * sy) / det;
        icpt = (sxx * sy - sx * sxy) / det;
        let mut r: Vec<f64> = xs
            .iter()
            .zip(ys)
            .map(|(&x, &y)| (y - slope * x - icpt).abs())
            .collect();
        r.sort_by(f64::total_cmp);
        sigma = (1.4826 * r[r.len() / 2]).max(1e-6);
        let k = 1.345 * sigma;
        for ((wi, &x), &y) in w.iter_mut().zip(xs).zip(ys) {
            let e = (y - slope * x - icpt).abs();
            *wi = if e <= k { 1.0 } else { k / e };
        }
    }
    // standard error of the intercept with the final weights
    let (mut sw, mut sx, mut sxx) = (0.0, 0.0, 0.0);
    for (&x, &wi) in xs.iter().zip(&w) {
        sw += wi;
        sx += wi * x;
        sxx += wi * x * x;
    }
    let det = sw * sxx - sx * sx;
    let n = w.iter().filter(|&&wi| wi >= 1.0).count();
    Some(StereoOffset {
        offset_px: icpt,
        sigma_px: sigma * (sxx / det).sqrt(),
        scale: slope,
        n,
        residual_px: sigma,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::SO3;
    use measurement::FeatureObs;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn pair() -> RectifiedPair {
        RectifiedPair {
            f: 718.856,
            fy: 718.856,
            b: 0.537,
            c0: [607.19, 185.22],
            cx1: 607.19,
        }
    }

    /// A car driving 1 m per frame past points 4–60 m away; the second camera's disparities
    /// carry an offset `e`, the poses a scale error `s`; pixel noise 0.15 px.
    fn drive(e: f64, s: f64, seed: u64) -> (Vec<FeatureFrame>, HashMap<i64, SE3<f64>>) {
        let pr = pair();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pts: Vec<Vector3<f64>> = (0..600)
            .map(|_| {
                let z: f64 = rng.random_range(8.0..90.0);
                Vector3::new(
                    rng.random_range(-0.6..0.6) * z,
                    rng.random_range(-0.2..0.2) * z,
                    z,
                )
            })
            .collect();
        let mut frames = Vec::new();
        let mut poses = HashMap::new();
        for k in 0..30 {
            let t_ns = k as i64 * 100_000_000;
            let yaw = 0.004 * k as f64;
            let pose = SE3::new(
                SO3::exp(&Vector3::new(0.0, yaw, 0.0)),
                Vector3::new(0.05 * k as f64, 0.0, k as f64),
            );
            // the estimate: translations scaled by s
            poses.insert(t_ns, SE3::new(pose.r, pose.t * s));
            let mut c0 = Vec::new();
            let mut c1 = Vec::new();
            for (id, p) in pts.iter().enumerate() {
                let q = pose.inverse().act(p);
                if q.z < 4.0 {
                    continue;
                }
                let u0 = pr.f * q.x / q.z + pr.c0[0] + rng.random_range(-0.25..0.25);
                let v = pr.fy * q.y / q.z + pr.c0[1] + rng.random_range(-0.25..0.25);
                if !(0.0..1241.0).contains(&u0) || !(0.0..376.0).contains(&v) {
                    continue;
                }
                let u1 = pr.f * (q.x - pr.b) / q.z + pr.cx1 + e + rng.random_range(-0.25..0.25);
                c0.push(FeatureObs {
                    id: id as u64,
                    uv: [u0, v],
                });
                c1.push(FeatureObs {
                    id: id as u64,
                    uv: [u1, v],
                });
            }
            frames.push(FeatureFrame {
                t_ns,
                cams: vec![c0, c1],
            });
        }
        (frames, poses)
    }

    #[test]
    fn the_offset_and_the_scale_are_recovered_from_a_drive() {
        for (e, s) in [(0.0, 1.0), (1.2, 1.12), (-0.8, 0.95)] {
            let (frames, poses) = drive(e, s, 7);
            let got = estimate(&pair(), &frames, &poses).unwrap();
            // u₁ carries +e, so the disparity u₀ − u₁ carries −e
            assert!((got.offset_px + e).abs() < 0.1, "{e} {s}: {got:?}");
            assert!((got.scale - s).abs() < 0.02, "{e} {s}: {got:?}");
            assert!(got.sigma_px < 0.05 && got.n > 1000, "{got:?}");
        }
    }

    #[test]
    fn only_rectified_pinhole_pairs_qualify() {
        let cam = |cx: f64, k1: f64| {
            Camera::from_params(
                CameraModelKind::PinholeRadtan,
                &[718.9, 718.9, cx, 185.2, k1, 0.0, 0.0, 0.0],
            )
            .unwrap()
        };
        let t = SE3::new(SO3::identity(), Vector3::new(0.54, 0.0, 0.0));
        let p = rectified_pair(&cam(607.0, 0.0), &cam(609.0, 0.0), &t).unwrap();
        assert_eq!((p.b, p.cx1), (0.54, 609.0));
        assert!(rectified_pair(&cam(607.0, 0.1), &cam(607.0, 0.0), &t).is_none());
        let tilted = SE3::new(SO3::exp(&Vector3::new(0.0, 0.01, 0.0)), t.t);
        assert!(rectified_pair(&cam(607.0, 0.0), &cam(607.0, 0.0), &tilted).is_none());
        let left = SE3::new(SO3::identity(), Vector3::new(-0.54, 0.0, 0.0));
        assert!(rectified_pair(&cam(607.0, 0.0), &cam(607.0, 0.0), &left).is_none());
    }
}
