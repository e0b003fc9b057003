//! Patch tracking: SE(2) inverse-compositional alignment of mean-normalized intensity patches,
//! coarse to fine over image pyramids, with a forward-backward check.
//!
//! A template is `N` pattern offsets `q_i` around the old position `p` (level pixels, upright).
//! With `S = Σ I_old(p + q_i)` the template intensities are `d_i = N·I_old(p + q_i)/S` (robust to
//! gain changes). The warp `W(q) = R(θ) q + t` maps offsets into the new image; the residual is
//! `r_i = n·I_new(W(q_i))/Σ_valid I_new − d_i`. Inverse compositional: the Jacobian
//! `J_i = ∂d_i(exp(ξ) q_i)/∂ξ = (N/S)(g_iᵀ[I₂ | (−q_y, q_x)ᵀ] − (I_i/S) Σ_k g_kᵀ[…])` is
//! evaluated once on the template, `H = Σ J_iᵀJ_i`, and every iteration
//! `W ← W · exp(−H⁻¹ Jᵀ r)`.

use crate::image::{ImageF32, Pyramid};
use serde::{Deserialize, Serialize};

/// Maximum number of pattern points.
pub const MAX_PATTERN: usize = 52;

/// Margin (px, per level) that template and warped points keep from the image border.
const BORDER: f32 = 2.0;

/// Patch sampling patterns (Basalt's family).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pattern {
    /// 52 points on the odd coordinates ±1..±7 inside a disc.
    Pattern52,
    /// Pattern52 scaled by 0.5 (Basalt's default, spacing 1 px, radius ≈ 3.8 px).
    #[default]
    Pattern51,
    /// Pattern52 scaled by 0.75.
    Pattern50,
}

impl Pattern {
    /// The offsets (px).
    pub fn points(self) -> Vec<[f32; 2]> {
        let s = match self {
            Pattern::Pattern52 => 1.0,
            Pattern::Pattern51 => 0.5,
            Pattern::Pattern50 => 0.75,
        };
        let mut v = Vec::with_capacity(MAX_PATTERN);
        for y in (-7i32..=7).step_by(2) {
            for x in (-7i32..=7).step_by(2) {
                // Odd coordinates with x² + y² ≤ 58 drop the three points of each corner.
                if x * x + y * y <= 58 {
                    v.push([x as f32 * s, y as f32 * s]);
                }
            }
        }
        debug_assert_eq!(v.len(), MAX_PATTERN);
        v
    }
}

/// Tracking parameters.
#[derive(Clone, Copy, Debug)]
pub struct TrackParams {
    /// Coarsest pyramid level used.
    pub levels: usize,
    /// Gauss–Newton iterations per level.
    pub max_iterations: usize,
    /// Stop a level's iterations when the translation step is below this (px at that level).
    pub convergence_eps: f32,
    /// Rotation is estimated on levels `0..rotation_levels` (translation only above).
    pub rotation_levels: usize,
    /// Forward-backward: maximum squared distance (px²) between a point and its round trip.
    pub max_recovered_dist2: f32,
}

/// A patch template on one level: normalized intensities and `H⁻¹Jᵀ` per point.
struct Template {
    n: usize,
    /// Number of valid points.
    nv: usize,
    /// Points inside the image (the others take no part).
    valid: [bool; MAX_PATTERN],
    d: [f32; MAX_PATTERN],
    hj: [[f32; 3]; MAX_PATTERN],
}

impl Template {
    /// Builds the template at `p` (level pixels) from the pattern points inside the image;
    /// `None` if half of them or more are outside, the mean is not positive or `H` is
    /// singular. `rotation = false` estimates translation only.
    #[inline]
    fn new(img: &ImageF32, p: [f32; 2], pattern: &[[f32; 2]], rotation: bool) -> Option<Template> {
        let n = pattern.len();
        let mut t = Template {
            n,
            nv: 0,
            valid: [false; MAX_PATTERN],
            d: [0.0; MAX_PATTERN],
            hj: [[0.0; 3]; MAX_PATTERN],
        };
        let mut sum = 0.0f32;
        let mut jsum = [0.0f32; 3];
        let mut nv = 0usize;
        for (i, q) in pattern.iter().enumerate() {
            let (x, y) = (p[0] + q[0], p[1] + q[1]);
            if !img.contains(x, y, BORDER) {
                continue;
            }
            let s = img.interp_grad(x, y);
            t.valid[i] = true;
            nv += 1;
            t.d[i] = s.v;
            // ∂I/∂ξ for ξ = (tx, ty, θ): g · (1, 0), g · (0, 1), g · (−q_y, q_x).
            let jr = if rotation {
                -q[1] * s.gx + q[0] * s.gy
            } else {
                0.0
            };
            let j = [s.gx, s.gy, jr];
            t.hj[i] = j;
            sum += s.v;
            for k in 0..3 {
                jsum[k] += j[k];
            }
        }
        let positive = sum > f32::EPSILON * nv as f32 && sum.is_finite();
        if 2 * nv <= n || !positive {
            return None;
        }
        t.nv = nv;
        let inv_s = 1.0 / sum;
        let scale = nv as f32 * inv_s;
        let mut h = [0.0f32; 6]; // upper triangle: 00 01 02 11 12 22
        for i in 0..n {
            if !t.valid[i] {
                continue;
            }
            let ii = t.d[i] * inv_s;
            let j = &mut t.hj[i];
            for k in 0..3 {
                j[k] = scale * (j[k] - ii * jsum[k]);
            }
            t.d[i] *= scale;
            h[0] += j[0] * j[0];
            h[1] += j[0] * j[1];
            h[2] += j[0] * j[2];
            h[3] += j[1] * j[1];
            h[4] += j[1] * j[2];
            h[5] += j[2] * j[2];
        }
        if !rotation {
            // Translation only: decouple θ (its column is zero) so that H stays invertible.
            h[5] = 1.0;
        }
        let hi = inv3_sym(&h)?;
        for i in 0..n {
            let j = t.hj[i];
            t.hj[i] = [
                hi[0] * j[0] + hi[1] * j[1] + hi[2] * j[2],
                hi[1] * j[0] + hi[3] * j[1] + hi[4] * j[2],
                hi[2] * j[0] + hi[4] * j[1] + hi[5] * j[2],
            ];
        }
        Some(t)
    }
}

/// Inverse of a symmetric 3×3 matrix given by its upper triangle (00 01 02 11 12 22).
#[inline]
fn inv3_sym(h: &[f32; 6]) -> Option<[f32; 6]> {
    let (a, b, c, d, e, f) = (h[0], h[1], h[2], h[3], h[4], h[5]);
    let c00 = d * f - e * e;
    let c01 = c * e - b * f;
    let c02 = b * e - c * d;
    let det = a * c00 + b * c01 + c * c02;
    // Relative test: a flat or one-dimensional patch has det ≈ 0 compared with the diagonal.
    let scale = a * d * f;
    let regular = det > 1e-6 * scale && det.is_finite();
    if !regular {
        return None;
    }
    let id = 1.0 / det;
    Some([
        c00 * id,
        c01 * id,
        c02 * id,
        (a * f - c * c) * id,
        (b * c - a * e) * id,
        (a * d - b * b) * id,
    ])
}

/// Aligns `tmpl` (on the old image, at offsets `pattern`) into `img`, refining the warp
/// (`t`: position, `cs`: cos/sin of the rotation) by up to `max_iterations` Gauss–Newton steps
/// and keeping the iterate with the smallest mean squared residual (inverse-compositional steps
/// are not guaranteed to descend). `false` if tracking failed.
#[inline]
fn align_level(
    img: &ImageF32,
    tmpl: &Template,
    pattern: &[[f32; 2]],
    t: &mut [f32; 2],
    cs: &mut [f32; 2],
    p: &TrackParams,
) -> bool {
    let n = tmpl.n;
    let mut vals = [0.0f32; MAX_PATTERN];
    let mut ok = [false; MAX_PATTERN];
    let mut best = (f32::INFINITY, *t, *cs);
    // Radius of the pattern: when the whole disc is inside, no point needs a bounds test.
    let radius = pattern
        .iter()
        .map(|q| q[0] * q[0] + q[1] * q[1])
        .fold(0.0f32, f32::max)
        .sqrt()
        + 1e-3;
    for it in 0..=p.max_iterations {
        let (c, s) = (cs[0], cs[1]);
        let mut sum = 0.0f32;
        let mut nv = 0usize;
        if tmpl.nv == n && img.contains(t[0], t[1], BORDER + radius) {
            for i in 0..n {
                let q = pattern[i];
                let x = c * q[0] - s * q[1] + t[0];
                let y = s * q[0] + c * q[1] + t[1];
                let v = img.interp(x, y);
                vals[i] = v;
                sum += v;
            }
            ok[..n].fill(true);
            nv = n;
        } else {
            for i in 0..n {
                let q = pattern[i];
                let x = c * q[0] - s * q[1] + t[0];
                let y = s * q[0] + c * q[1] + t[1];
                if tmpl.valid[i] && img.contains(x, y, BORDER) {
                    let v = img.interp(x, y);
                    vals[i] = v;
                    ok[i] = true;
                    sum += v;
                    nv += 1;
                } else {
                    ok[i] = false;
                }
            }
        }
        let positive = sum > f32::EPSILON;
        if 2 * nv <= n || !positive {
            if it == 0 {
                return false;
            }
            break;
        }
        let scale = nv as f32 / sum;
        let mut inc = [0.0f32; 3];
        let mut r2 = 0.0f32;
        for i in 0..n {
            if ok[i] {
                let r = vals[i] * scale - tmpl.d[i];
                r2 += r * r;
                let hj = &tmpl.hj[i];
                inc[0] -= hj[0] * r;
                inc[1] -= hj[1] * r;
                inc[2] -= hj[2] * r;
            }
        }
        let r2 = r2 / nv as f32;
        if r2 < best.0 {
            best = (r2, *t, *cs);
        }
        if it == p.max_iterations {
            break;
        }
        if !(inc[0].is_finite() && inc[1].is_finite() && inc[2].is_finite())
            || inc.iter().any(|v| v.abs() >= 1e6)
        {
            return false;
        }
        // W ← W · exp(inc), exp of se(2): (R(θ), V(θ) ν).
        let th = inc[2];
        let (sn, cn) = th.sin_cos();
        let (a, b) = if th.abs() < 1e-4 {
            (1.0 - th * th / 6.0, 0.5 * th)
        } else {
            (sn / th, (1.0 - cn) / th)
        };
        let vx = a * inc[0] - b * inc[1];
        let vy = b * inc[0] + a * inc[1];
        t[0] += c * vx - s * vy;
        t[1] += s * vx + c * vy;
        *cs = [c * cn - s * sn, s * cn + c * sn];
        if !img.contains(t[0], t[1], BORDER) {
            return false;
        }
        if vx * vx + vy * vy < p.convergence_eps * p.convergence_eps
            && (th * 3.0).abs() < p.convergence_eps
        {
            break;
        }
    }
    if !best.0.is_finite() {
        return false;
    }
    (*t, *cs) = (best.1, best.2);
    true
}

/// Tracks the point at `p_old` (level-0 px) of `old` into `new`, starting at `guess`.
/// Coarse to fine; levels where the template does not fit inside the image are skipped.
/// Returns the new level-0 position.
pub fn track(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    pattern: &[[f32; 2]],
    p: &TrackParams,
) -> Option<[f32; 2]> {
    let top = p.levels.min(old.levels.len() - 1).min(new.levels.len() - 1);
    let sc = 1.0 / (1u32 << top) as f32;
    let mut t = [guess[0] * sc, guess[1] * sc];
    let mut cs = [1.0f32, 0.0];
    for l in (0..=top).rev() {
        if l < top {
            t = [t[0] * 2.0, t[1] * 2.0];
        }
        let sc = 1.0 / (1u32 << l) as f32;
        let po = [p_old[0] * sc, p_old[1] * sc];
        let Some(tmpl) = Template::new(&old.levels[l], po, pattern, l < p.rotation_levels) else {
            if l == 0 {
                return None;
            }
            continue;
        };
        if !new.levels[l].contains(t[0], t[1], BORDER) {
            if l == 0 {
                return None;
            }
            continue;
        }
        if !align_level(&new.levels[l], &tmpl, pattern, &mut t, &mut cs, p) {
            return None;
        }
    }
    Some(t)
}

/// [`track`] forward, then back from the result (starting at `result − (guess − p_old)`);
/// the track is kept if the round trip lands within `max_recovered_dist2` of `p_old`.
pub fn track_fb(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    pattern: &[[f32; 2]],
    p: &TrackParams,
) -> Option<[f32; 2]> {
    let fwd = track(old, new, p_old, guess, pattern, p)?;
    let back_guess = [
        fwd[0] - (guess[0] - p_old[0]),
        fwd[1] - (guess[1] - p_old[1]),
    ];
    let back = track(new, old, fwd, back_guess, pattern, p)?;
    let (dx, dy) = (back[0] - p_old[0], back[1] - p_old[1]);
    (dx * dx + dy * dy < p.max_recovered_dist2).then_some(fwd)
}
