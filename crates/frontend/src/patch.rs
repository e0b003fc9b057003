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
//!
//! Speed: the Pattern51 points fill an 8×8 block, so a translation-only template or iterate
//! shares one set of bilinear weights and runs row-wise (in AVX2 registers where the CPU has
//! them, the same arithmetic lane by lane, bit for bit the portable result); a block that
//! overhangs the border is gathered and masked; one template buffer serves a track's levels.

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

/// How far (level px) the backward track of [`track_fb`] is started from its answer per
/// pyramid level it uses: level 0 alone within this, one more level per doubling.
const BACK_REACH_PX: f32 = 1.0;

/// Template slots: the pattern points in pattern order, or the 8×8 block holding them.
const SLOTS: usize = 64;

/// Side of the block layout.
const BLOCK: usize = 8;

/// Sum of 64 values in a fixed order: eight lanes (slot mod 8) summed down the rows, then the
/// lanes pairwise. The same on every target (vectorizes as it stands).
#[inline(always)]
fn lanes_sum(a: &[f32; SLOTS]) -> f32 {
    let mut l = [0.0f32; BLOCK];
    for row in a.chunks_exact(BLOCK) {
        for (li, v) in l.iter_mut().zip(row) {
            *li += v;
        }
    }
    reduce8(&l)
}

/// `Σ a·b` over 64 values, in the order of [`lanes_sum`].
#[inline(always)]
fn lanes_dot(a: &[f32; SLOTS], b: &[f32; SLOTS]) -> f32 {
    let mut l = [0.0f32; BLOCK];
    for (ra, rb) in a.chunks_exact(BLOCK).zip(b.chunks_exact(BLOCK)) {
        for ((li, x), y) in l.iter_mut().zip(ra).zip(rb) {
            *li += x * y;
        }
    }
    reduce8(&l)
}

#[inline(always)]
fn reduce8(l: &[f32; BLOCK]) -> f32 {
    ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))
}

/// How a pattern's points sit in a template's [`SLOTS`].
///
/// A pattern whose points lie on a 1-px grid inside an 8×8 square (Pattern51) takes the
/// *block* layout: slot `8·row + col` is the offset `q0 + (col, row)`, pattern points or not
/// (a `mask` of 0 marks the others). A translation-only sample of the whole block shares one
/// set of bilinear weights and reads 9 contiguous pixels per row, so it runs row-wise in SIMD.
/// Other patterns keep one slot per point (in pattern order), with the shared-weight [`Grid`]
/// when the points differ by whole pixels (Pattern52).
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    /// Slots in use (`0..n`).
    n: usize,
    /// Pattern points.
    npat: usize,
    /// Offset of each slot.
    q: [[f32; 2]; SLOTS],
    /// 1.0 where the slot holds a pattern point, else 0.0.
    mask: [f32; SLOTS],
    /// The slot of each pattern point.
    slot_of: [usize; MAX_PATTERN],
    /// The block layout (see above).
    block: bool,
    /// The shared-weight grid over the slots (width-independent part).
    grid: Option<Grid>,
    /// Largest `|q|` of the pattern plus a little: the disc that must lie inside the image.
    radius: f32,
}

impl Layout {
    /// Where the first slot's offset lands around `p` (the block's or grid's origin).
    #[inline(always)]
    fn first_at(&self, p: [f32; 2]) -> [f32; 2] {
        [p[0] + self.q[0][0], p[1] + self.q[0][1]]
    }

    /// The layout of `pattern` (at most [`MAX_PATTERN`] points).
    pub fn new(pattern: &[[f32; 2]]) -> Layout {
        Self::build(pattern, true)
    }

    /// One slot per point in pattern order; `fast = false` also drops the shared-weight grid.
    fn build(pattern: &[[f32; 2]], fast: bool) -> Layout {
        assert!(
            pattern.len() <= MAX_PATTERN,
            "at most {MAX_PATTERN} pattern points"
        );
        let radius = pattern
            .iter()
            .map(|q| q[0] * q[0] + q[1] * q[1])
            .fold(0.0f32, f32::max)
            .sqrt()
            + 1e-3;
        let mut lay = Layout {
            n: pattern.len(),
            npat: pattern.len(),
            q: [[0.0; 2]; SLOTS],
            mask: [0.0; SLOTS],
            slot_of: [0; MAX_PATTERN],
            block: false,
            grid: None,
            radius,
        };
        if fast && let Some(q0) = Self::block_origin(pattern, radius) {
            lay.n = SLOTS;
            lay.block = true;
            for (k, q) in lay.q.iter_mut().enumerate() {
                *q = [q0[0] + (k % BLOCK) as f32, q0[1] + (k / BLOCK) as f32];
            }
            for (i, q) in pattern.iter().enumerate() {
                let (dx, dy) = ((q[0] - q0[0]) as usize, (q[1] - q0[1]) as usize);
                let k = dy * BLOCK + dx;
                lay.slot_of[i] = k;
                lay.mask[k] = 1.0;
            }
            return lay;
        }
        for (i, q) in pattern.iter().enumerate() {
            lay.q[i] = *q;
            lay.mask[i] = 1.0;
            lay.slot_of[i] = i;
        }
        if fast {
            lay.grid = Grid::new(pattern);
        }
        lay
    }

    /// The block's first offset when every point is `q0 + (col, row)` with whole
    /// `0 ≤ col, row < 8`, the points are distinct and the block lies inside the pattern's disc
    /// bounding square (so the disc test covers every block pixel).
    fn block_origin(pattern: &[[f32; 2]], radius: f32) -> Option<[f32; 2]> {
        let first = pattern.first()?;
        let mut q0 = *first;
        for q in pattern {
            q0 = [q0[0].min(q[0]), q0[1].min(q[1])];
        }
        let mut seen = [false; SLOTS];
        for q in pattern {
            let (dx, dy) = (q[0] - q0[0], q[1] - q0[1]);
            if dx.fract() != 0.0 || dy.fract() != 0.0 || dx >= BLOCK as f32 || dy >= BLOCK as f32 {
                return None;
            }
            let k = dy as usize * BLOCK + dx as usize;
            if seen[k] {
                return None;
            }
            seen[k] = true;
        }
        let far = (BLOCK - 1) as f32;
        let inside = [q0[0], q0[1], q0[0] + far, q0[1] + far]
            .iter()
            .all(|c| c.abs() <= radius);
        inside.then_some(q0)
    }
}

/// The bilinear weights shared by the block at `b` (its first slot): index of its top-left
/// pixel and the fractions. The caller guarantees `b ≥ 0` and the 9×9 pixels inside.
#[inline(always)]
fn block_base(img: &ImageF32, b: [f32; 2]) -> (usize, f32, f32) {
    let (ix, iy) = (b[0] as usize, b[1] as usize);
    (iy * img.width + ix, b[0] - ix as f32, b[1] - iy as f32)
}

/// Horizontal interpolation of one row of 9 pixels at fraction `fx`, and its differences.
#[inline(always)]
fn row_lerp(d: &[f32], k: usize, fx: f32) -> ([f32; BLOCK], [f32; BLOCK]) {
    let r: &[f32; BLOCK + 1] = d[k..k + BLOCK + 1].try_into().expect("9 pixels");
    let mut h = [0.0f32; BLOCK];
    let mut g = [0.0f32; BLOCK];
    for x in 0..BLOCK {
        g[x] = r[x + 1] - r[x];
        h[x] = r[x] + fx * g[x];
    }
    (h, g)
}

/// Side of the pixel square under a block (its bilinear corners).
const SPAN: usize = BLOCK + 1;

/// Bilinear values of the 8×8 block whose top-left pixel is index `k` of `d` (rows `stride`
/// apart; see [`block_base`]), at fractions `fx`, `fy`: the same arithmetic as
/// [`ImageF32::interp`] per pixel.
#[inline(always)]
fn sample_block_in(d: &[f32], k: usize, stride: usize, fx: f32, fy: f32, out: &mut [f32; SLOTS]) {
    let (mut top, _) = row_lerp(d, k, fx);
    for (r, o) in out.chunks_exact_mut(BLOCK).enumerate() {
        let (bot, _) = row_lerp(d, k + (r + 1) * stride, fx);
        for x in 0..BLOCK {
            o[x] = top[x] + fy * (bot[x] - top[x]);
        }
        top = bot;
    }
}

/// Values and gradients of the 8×8 block at `b`, the arithmetic of [`ImageF32::interp_grad`].
#[inline(always)]
fn sample_block_grad(
    img: &ImageF32,
    b: [f32; 2],
    v: &mut [f32; SLOTS],
    gx: &mut [f32; SLOTS],
    gy: &mut [f32; SLOTS],
) {
    let (k, fx, fy) = block_base(img, b);
    sample_block_grad_in(&img.data, k, img.width, fx, fy, v, gx, gy);
}

/// [`sample_block_grad`] on rows `stride` apart from index `k` of `d`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sample_block_grad_in(
    d: &[f32],
    k: usize,
    stride: usize,
    fx: f32,
    fy: f32,
    v: &mut [f32; SLOTS],
    gx: &mut [f32; SLOTS],
    gy: &mut [f32; SLOTS],
) {
    let (mut top, mut gt) = row_lerp(d, k, fx);
    for r in 0..BLOCK {
        let (bot, gb) = row_lerp(d, k + (r + 1) * stride, fx);
        let s = r * BLOCK;
        for x in 0..BLOCK {
            v[s + x] = top[x] + fy * (bot[x] - top[x]);
            gx[s + x] = gt[x] + fy * (gb[x] - gt[x]);
            gy[s + x] = bot[x] - top[x];
        }
        (top, gt) = (bot, gb);
    }
}

/// A block that overhangs the image border (near the edges of the coarse levels, where the
/// disc test fails for a third of the points): its `SPAN`×`SPAN` pixels from the floor of `b`
/// copied into `buf`, each read clamped into the image, and the fractions. Clamped pixels lie
/// only under slots that fail the per-point test `contains(x, y, BORDER)` (a slot inside keeps
/// its four bilinear corners in the image), which the caller masks out; the others then get
/// the values the whole-image block would.
#[inline(always)]
fn gather_block(img: &ImageF32, b: [f32; 2], buf: &mut [f32; SPAN * SPAN]) -> (f32, f32) {
    let (fx0, fy0) = (b[0].floor(), b[1].floor());
    let (ix, iy) = (fx0 as isize, fy0 as isize);
    let (w, h) = (img.width as isize, img.height as isize);
    for (r, dst) in buf.chunks_exact_mut(SPAN).enumerate() {
        let y = (iy + r as isize).clamp(0, h - 1) as usize;
        let row = &img.data[y * img.width..(y + 1) * img.width];
        if ix >= 0 && ix + SPAN as isize <= w {
            dst.copy_from_slice(&row[ix as usize..ix as usize + SPAN]);
        } else {
            for (c, d) in dst.iter_mut().enumerate() {
                *d = row[(ix + c as isize).clamp(0, w - 1) as usize];
            }
        }
    }
    (b[0] - fx0, b[1] - fy0)
}

/// 1.0 for the slots whose point `p + q` passes the per-point border test (and `valid`), else
/// 0.0; returns their number. The arithmetic of the per-point paths (`x = q + p`).
#[inline(always)]
fn border_mask(
    img: &ImageF32,
    lay: &Layout,
    p: [f32; 2],
    valid: &[f32; SLOTS],
    ok: &mut [f32; SLOTS],
) -> usize {
    // `img.contains(x, y, BORDER)` with its bounds computed once, branch-free (vectorizes)
    let (x_hi, y_hi) = (
        img.width as f32 - 1.0 - BORDER,
        img.height as f32 - 1.0 - BORDER,
    );
    let mut nv = 0;
    for k in 0..SLOTS {
        let (x, y) = (lay.q[k][0] + p[0], lay.q[k][1] + p[1]);
        let inside = (valid[k] != 0.0) & (x >= BORDER) & (y >= BORDER) & (x <= x_hi) & (y <= y_hi);
        ok[k] = inside as u32 as f32;
        nv += inside as usize;
    }
    nv
}

/// A patch template on one level: normalized intensities and `H⁻¹Jᵀ` per slot (zero in the
/// slots that take no part).
struct Template {
    /// Number of valid points.
    nv: usize,
    /// 1.0 for the pattern points inside the image (the others take no part), else 0.0.
    valid: [f32; SLOTS],
    d: [f32; SLOTS],
    /// `H⁻¹Jᵀ`, one row per parameter (tx, ty, θ); without rotation the θ row is not read
    /// (zero from [`Template::new`], left as it was by [`Template::fill`]).
    hj: [[f32; SLOTS]; 3],
    /// Whether θ is estimated.
    rotation: bool,
}

impl Template {
    /// A zero template, to be filled by [`Template::fill`].
    fn empty() -> Template {
        Template {
            nv: 0,
            valid: [0.0; SLOTS],
            d: [0.0; SLOTS],
            hj: [[0.0; SLOTS]; 3],
            rotation: false,
        }
    }

    /// Builds the template at `p` (level pixels) from the pattern points inside the image;
    /// `None` if half of them or more are outside, the mean is not positive or `H` is
    /// singular. `rotation = false` estimates translation only. `grid`: the layout's grid for
    /// this image's width.
    #[cfg(test)]
    fn new(
        img: &ImageF32,
        p: [f32; 2],
        lay: &Layout,
        grid: Option<&Grid>,
        rotation: bool,
    ) -> Option<Template> {
        let mut t = Template::empty();
        t.fill::<false>(img, p, lay, grid, rotation).then_some(t)
    }

    /// [`Template::new`] into `self` (whose earlier contents do not matter; a translation-only
    /// template leaves the θ row, which nothing reads then); `false` where `new` gives `None`.
    /// `AVX2`: the whole translation-only block in registers ([`Template::fill_block_avx2`];
    /// callers compiled for AVX2 only).
    #[inline(always)]
    fn fill<const AVX2: bool>(
        &mut self,
        img: &ImageF32,
        p: [f32; 2],
        lay: &Layout,
        grid: Option<&Grid>,
        rotation: bool,
    ) -> bool {
        let n = lay.n;
        let t = self;
        t.rotation = rotation;
        let mut v = [0.0f32; SLOTS];
        let mut gx = [0.0f32; SLOTS];
        let mut gy = [0.0f32; SLOTS];
        let full = img.contains(p[0], p[1], BORDER + lay.radius);
        #[cfg(target_arch = "x86_64")]
        if AVX2 && lay.block && full && !rotation {
            let (k, fx, fy) = block_base(img, lay.first_at(p));
            // SAFETY: AVX2 = true only in code compiled for AVX2 (track_avx2, track_fb_avx2),
            // which runs after the CPU was found to have it.
            return unsafe { t.fill_block_avx2(&img.data, k, img.width, [fx, fy], lay) };
        }
        if !(lay.block && full) {
            // the paths below set only the slots that take part
            t.valid = [0.0; SLOTS];
        }
        let nv;
        if lay.block {
            let b = lay.first_at(p);
            if full {
                sample_block_grad(img, b, &mut v, &mut gx, &mut gy);
                t.valid = lay.mask;
                nv = lay.npat;
            } else {
                // the block overhangs the border: masked per slot
                let mut buf = [0.0f32; SPAN * SPAN];
                let (fx, fy) = gather_block(img, b, &mut buf);
                sample_block_grad_in(&buf, 0, SPAN, fx, fy, &mut v, &mut gx, &mut gy);
                nv = border_mask(img, lay, p, &lay.mask, &mut t.valid);
            }
            for k in 0..SLOTS {
                let m = t.valid[k];
                v[k] *= m;
                gx[k] *= m;
                gy[k] *= m;
            }
        } else if let (Some(g), true) = (grid, full) {
            let [x, y] = lay.first_at(p);
            let (ix, iy) = (x.floor(), y.floor());
            let (b, fx, fy) = (iy as usize * img.width + ix as usize, x - ix, y - iy);
            let w = img.width;
            for i in 0..n {
                let k = (b as isize + g.off[i]) as usize;
                let (a, bb, c, e) = (
                    img.data[k],
                    img.data[k + 1],
                    img.data[k + w],
                    img.data[k + w + 1],
                );
                let top = a + fx * (bb - a);
                let bot = c + fx * (e - c);
                v[i] = top + fy * (bot - top);
                gx[i] = (bb - a) + fy * ((e - c) - (bb - a));
                gy[i] = bot - top;
                t.valid[i] = 1.0;
            }
            nv = n;
        } else {
            let mut cnt = 0;
            for i in 0..n {
                let q = lay.q[i];
                let (x, y) = (p[0] + q[0], p[1] + q[1]);
                if lay.mask[i] == 0.0 || !img.contains(x, y, BORDER) {
                    continue;
                }
                let s = img.interp_grad(x, y);
                v[i] = s.v;
                gx[i] = s.gx;
                gy[i] = s.gy;
                t.valid[i] = 1.0;
                cnt += 1;
            }
            nv = cnt;
        }
        let sum = lanes_sum(&v);
        let positive = sum > f32::EPSILON * nv as f32 && sum.is_finite();
        if 2 * nv <= lay.npat || !positive {
            return false;
        }
        t.nv = nv;
        let inv_s = 1.0 / sum;
        let scale = nv as f32 * inv_s;
        let [j0, j1, j2] = &mut t.hj;
        if !rotation {
            // Translation only: θ decoupled (H₂₂ = 1) keeps H invertible, and the θ row is
            // left alone (zero from `new`; nothing reads it): the values of the 3-parameter
            // form, without its zero work.
            let jsum = [lanes_sum(&gx), lanes_sum(&gy)];
            for k in 0..SLOTS {
                let ii = v[k] * inv_s;
                j0[k] = scale * (gx[k] - ii * jsum[0]);
                j1[k] = scale * (gy[k] - ii * jsum[1]);
                t.d[k] = v[k] * scale;
            }
            let h = [
                lanes_dot(j0, j0),
                lanes_dot(j0, j1),
                0.0,
                lanes_dot(j1, j1),
                0.0,
                1.0,
            ];
            let Some(hi) = inv3_sym(&h) else {
                return false;
            };
            for k in 0..SLOTS {
                let (a, b) = (j0[k], j1[k]);
                j0[k] = hi[0] * a + hi[1] * b;
                j1[k] = hi[1] * a + hi[3] * b;
            }
            return true;
        }
        // ∂I/∂ξ for ξ = (tx, ty, θ): g · (1, 0), g · (0, 1), g · (−q_y, q_x).
        let mut jr = [0.0f32; SLOTS];
        for k in 0..SLOTS {
            jr[k] = -lay.q[k][1] * gx[k] + lay.q[k][0] * gy[k];
        }
        let jsum = [lanes_sum(&gx), lanes_sum(&gy), lanes_sum(&jr)];
        // Slots that take no part hold zeros and stay zero.
        for k in 0..SLOTS {
            let ii = v[k] * inv_s;
            j0[k] = scale * (gx[k] - ii * jsum[0]);
            j1[k] = scale * (gy[k] - ii * jsum[1]);
            j2[k] = scale * (jr[k] - ii * jsum[2]);
            t.d[k] = v[k] * scale;
        }
        // upper triangle: 00 01 02 11 12 22
        let h = [
            lanes_dot(j0, j0),
            lanes_dot(j0, j1),
            lanes_dot(j0, j2),
            lanes_dot(j1, j1),
            lanes_dot(j1, j2),
            lanes_dot(j2, j2),
        ];
        let Some(hi) = inv3_sym(&h) else {
            return false;
        };
        for k in 0..SLOTS {
            let (a, b, c) = (j0[k], j1[k], j2[k]);
            j0[k] = hi[0] * a + hi[1] * b + hi[2] * c;
            j1[k] = hi[1] * a + hi[3] * b + hi[4] * c;
            j2[k] = hi[2] * a + hi[4] * b + hi[5] * c;
        }
        true
    }

    /// [`Template::fill`] of a translation-only template whose whole block is inside the image,
    /// its top-left pixel index `k` of `d` (rows `stride` apart, bilinear fractions `f`), in
    /// AVX2 registers, one block row per vector: every lane does the portable form's
    /// operations in its order (no fused multiply-add; sums down the rows, then the lanes as
    /// [`reduce8`] pairs them), so the template is the same bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn fill_block_avx2(
        &mut self,
        d: &[f32],
        k: usize,
        stride: usize,
        f: [f32; 2],
        lay: &Layout,
    ) -> bool {
        use std::arch::x86_64::*;
        let (vfx, vfy) = (_mm256_set1_ps(f[0]), _mm256_set1_ps(f[1]));
        let lerp = |r: usize| row_lerp_avx2(block_row(d, k, stride, r), vfx);
        let mut v = [_mm256_setzero_ps(); BLOCK];
        let mut gx = [_mm256_setzero_ps(); BLOCK];
        let mut gy = [_mm256_setzero_ps(); BLOCK];
        let (mut sv, mut sx, mut sy) = (
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
        );
        let (mut top, mut gt) = lerp(0);
        for r in 0..BLOCK {
            let (bot, gb) = lerp(r + 1);
            let m = lane(&lay.mask, r);
            v[r] = _mm256_mul_ps(
                _mm256_add_ps(top, _mm256_mul_ps(vfy, _mm256_sub_ps(bot, top))),
                m,
            );
            gx[r] = _mm256_mul_ps(
                _mm256_add_ps(gt, _mm256_mul_ps(vfy, _mm256_sub_ps(gb, gt))),
                m,
            );
            gy[r] = _mm256_mul_ps(_mm256_sub_ps(bot, top), m);
            sv = _mm256_add_ps(sv, v[r]);
            sx = _mm256_add_ps(sx, gx[r]);
            sy = _mm256_add_ps(sy, gy[r]);
            (top, gt) = (bot, gb);
        }
        let nv = lay.npat;
        let sum = reduce_lanes(sv);
        let positive = sum > f32::EPSILON * nv as f32 && sum.is_finite();
        if 2 * nv <= lay.npat || !positive {
            return false;
        }
        self.valid = lay.mask;
        self.nv = nv;
        let inv_s = 1.0 / sum;
        let scale = nv as f32 * inv_s;
        let (vinv, vscale) = (_mm256_set1_ps(inv_s), _mm256_set1_ps(scale));
        let (js0, js1) = (
            _mm256_set1_ps(reduce_lanes(sx)),
            _mm256_set1_ps(reduce_lanes(sy)),
        );
        let (mut h00, mut h01, mut h11) = (
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
        );
        let mut j0 = [_mm256_setzero_ps(); BLOCK];
        let mut j1 = [_mm256_setzero_ps(); BLOCK];
        for r in 0..BLOCK {
            let ii = _mm256_mul_ps(v[r], vinv);
            j0[r] = _mm256_mul_ps(vscale, _mm256_sub_ps(gx[r], _mm256_mul_ps(ii, js0)));
            j1[r] = _mm256_mul_ps(vscale, _mm256_sub_ps(gy[r], _mm256_mul_ps(ii, js1)));
            store_lane(&mut self.d, r, _mm256_mul_ps(v[r], vscale));
            h00 = _mm256_add_ps(h00, _mm256_mul_ps(j0[r], j0[r]));
            h01 = _mm256_add_ps(h01, _mm256_mul_ps(j0[r], j1[r]));
            h11 = _mm256_add_ps(h11, _mm256_mul_ps(j1[r], j1[r]));
        }
        let h = [
            reduce_lanes(h00),
            reduce_lanes(h01),
            0.0,
            reduce_lanes(h11),
            0.0,
            1.0,
        ];
        let Some(hi) = inv3_sym(&h) else {
            return false;
        };
        let (a0, a1, a3) = (
            _mm256_set1_ps(hi[0]),
            _mm256_set1_ps(hi[1]),
            _mm256_set1_ps(hi[3]),
        );
        let [o0, o1, _] = &mut self.hj;
        for r in 0..BLOCK {
            let (a, b) = (j0[r], j1[r]);
            store_lane(
                o0,
                r,
                _mm256_add_ps(_mm256_mul_ps(a0, a), _mm256_mul_ps(a1, b)),
            );
            store_lane(
                o1,
                r,
                _mm256_add_ps(_mm256_mul_ps(a1, a), _mm256_mul_ps(a3, b)),
            );
        }
        true
    }
}

/// Row `r` (`0..=BLOCK`) of the `SPAN`×`SPAN` pixels under a block whose top-left pixel is
/// index `k` of `d`, rows `stride` apart.
#[inline(always)]
fn block_row(d: &[f32], k: usize, stride: usize, r: usize) -> &[f32; SPAN] {
    let i = k + r * stride;
    d[i..i + SPAN].try_into().expect("9 pixels")
}

/// [`row_lerp`] of one row of 9 pixels in AVX2 registers: the interpolated values
/// `r[x] + fx·g` and the differences `g = r[x+1] − r[x]`, the same operations per lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn row_lerp_avx2(
    r: &[f32; SPAN],
    fx: std::arch::x86_64::__m256,
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    // SAFETY: `r` holds 9 values, so both 8-wide loads are in bounds.
    let (a, b) = unsafe {
        (
            _mm256_loadu_ps(r.as_ptr()),
            _mm256_loadu_ps(r.as_ptr().add(1)),
        )
    };
    let g = _mm256_sub_ps(b, a);
    (_mm256_add_ps(a, _mm256_mul_ps(fx, g)), g)
}

/// Block row `r` (slots `8r..8r+8`) of a slot array as an AVX2 vector.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn lane(a: &[f32; SLOTS], r: usize) -> std::arch::x86_64::__m256 {
    let row: &[f32; BLOCK] = a[r * BLOCK..r * BLOCK + BLOCK].try_into().expect("8 slots");
    // SAFETY: `row` holds the 8 values loaded.
    unsafe { std::arch::x86_64::_mm256_loadu_ps(row.as_ptr()) }
}

/// Stores `v` into block row `r` of a slot array.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn store_lane(a: &mut [f32; SLOTS], r: usize, v: std::arch::x86_64::__m256) {
    let row: &mut [f32; BLOCK] = (&mut a[r * BLOCK..r * BLOCK + BLOCK])
        .try_into()
        .expect("8 slots");
    // SAFETY: `row` holds the 8 values stored.
    unsafe { std::arch::x86_64::_mm256_storeu_ps(row.as_mut_ptr(), v) }
}

/// The sum of an AVX2 vector's lanes in [`reduce8`]'s order,
/// `((l0+l1)+(l2+l3)) + ((l4+l5)+(l6+l7))`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn reduce_lanes(v: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let h = _mm256_hadd_ps(v, v);
    let h = _mm256_hadd_ps(h, h);
    _mm_cvtss_f32(_mm_add_ss(
        _mm256_castps256_ps128(h),
        _mm256_extractf128_ps::<1>(h),
    ))
}

/// Inverse of a symmetric 3×3 matrix given by its upper triangle (00 01 02 11 12 22).
#[inline(always)]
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

/// Pattern points whose offsets differ from the first one's by whole pixels (Pattern52: 2 px
/// apart) all share one set of bilinear weights at any translation, so a sample is four loads
/// at precomputed index offsets and three multiply-adds, with no per-point rounding or bounds
/// test. Built per image width by [`Grid::for_width`].
#[derive(Clone, Copy, Debug)]
struct Grid {
    /// Integer offsets `(dx, dy)` of each point from point 0.
    d: [(i32, i32); MAX_PATTERN],
    /// `dy·width + dx` for the current width.
    off: [isize; MAX_PATTERN],
}

impl Grid {
    /// `None` unless every offset differs from the first by whole pixels.
    fn new(pattern: &[[f32; 2]]) -> Option<Grid> {
        let q0 = *pattern.first()?;
        let mut d = [(0, 0); MAX_PATTERN];
        for (i, q) in pattern.iter().enumerate() {
            let (dx, dy) = (q[0] - q0[0], q[1] - q0[1]);
            if dx.fract() != 0.0 || dy.fract() != 0.0 {
                return None;
            }
            d[i] = (dx as i32, dy as i32);
        }
        Some(Grid {
            d,
            off: [0; MAX_PATTERN],
        })
    }

    #[inline(always)]
    fn for_width(mut self, n: usize, width: usize) -> Grid {
        for i in 0..n {
            let (dx, dy) = self.d[i];
            self.off[i] = dy as isize * width as isize + dx as isize;
        }
        self
    }
}

/// One iterate from its masked samples `vals` (`ok`: 1.0 where a point takes part, `nv` of
/// them): their sum, `rᵀr` of the mean-normalized residual `r = (vals·nv/sum − d)·ok`, and the
/// step `−H⁻¹Jᵀr` (the θ row only with rotation). A sum that is not positive gives values the
/// caller discards.
#[inline(always)]
fn residual_step(
    vals: &[f32; SLOTS],
    ok: &[f32; SLOTS],
    nv: usize,
    tmpl: &Template,
) -> (f32, f32, [f32; 3]) {
    let sum = lanes_sum(vals);
    let scale = nv as f32 / sum;
    let mut r = [0.0f32; SLOTS];
    for k in 0..SLOTS {
        r[k] = (vals[k] * scale - tmpl.d[k]) * ok[k];
    }
    let inc2 = if tmpl.rotation {
        -lanes_dot(&tmpl.hj[2], &r)
    } else {
        0.0
    };
    let inc = [
        -lanes_dot(&tmpl.hj[0], &r),
        -lanes_dot(&tmpl.hj[1], &r),
        inc2,
    ];
    (sum, lanes_dot(&r, &r), inc)
}

/// [`residual_step`] of the whole block at pixel index `k` of `d` (rows `stride` apart, bilinear
/// fractions `f`), sampled with [`sample_block_in`] and masked by the layout's mask. `AVX2`:
/// the same arithmetic in registers ([`block_step_avx2`]; callers compiled for AVX2 only).
#[inline(always)]
fn block_step<const AVX2: bool>(
    d: &[f32],
    k: usize,
    stride: usize,
    f: [f32; 2],
    lay: &Layout,
    tmpl: &Template,
) -> (f32, f32, [f32; 3]) {
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        // SAFETY: AVX2 = true only in code compiled for AVX2 (track_avx2, track_fb_avx2),
        // which runs after the CPU was found to have it.
        return unsafe { block_step_avx2(d, k, stride, f, lay, tmpl) };
    }
    let mut vals = [0.0f32; SLOTS];
    sample_block_in(d, k, stride, f[0], f[1], &mut vals);
    for (v, m) in vals.iter_mut().zip(&lay.mask) {
        *v *= m;
    }
    residual_step(&vals, &lay.mask, lay.npat, tmpl)
}

/// [`block_step`] in AVX2 registers, one block row per vector: every lane does the portable
/// form's operations in its order (no fused multiply-add; sums down the rows, then the lanes
/// as [`reduce8`] pairs them), so the results are the same bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn block_step_avx2(
    d: &[f32],
    k: usize,
    stride: usize,
    f: [f32; 2],
    lay: &Layout,
    tmpl: &Template,
) -> (f32, f32, [f32; 3]) {
    use std::arch::x86_64::*;
    let (vfx, vfy) = (_mm256_set1_ps(f[0]), _mm256_set1_ps(f[1]));
    let lerp = |r: usize| row_lerp_avx2(block_row(d, k, stride, r), vfx).0;
    let mut v = [_mm256_setzero_ps(); BLOCK];
    let mut acc = _mm256_setzero_ps();
    let mut top = lerp(0);
    for (r, vr) in v.iter_mut().enumerate() {
        let bot = lerp(r + 1);
        let o = _mm256_add_ps(top, _mm256_mul_ps(vfy, _mm256_sub_ps(bot, top)));
        *vr = _mm256_mul_ps(o, lane(&lay.mask, r));
        acc = _mm256_add_ps(acc, *vr);
        top = bot;
    }
    let sum = reduce_lanes(acc);
    let scale = _mm256_set1_ps(lay.npat as f32 / sum);
    let [h0, h1, h2] = &tmpl.hj;
    let (mut rr, mut i0, mut i1, mut i2) = (
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
    );
    for (r, vr) in v.iter().enumerate() {
        let e = _mm256_sub_ps(_mm256_mul_ps(*vr, scale), lane(&tmpl.d, r));
        let e = _mm256_mul_ps(e, lane(&lay.mask, r));
        rr = _mm256_add_ps(rr, _mm256_mul_ps(e, e));
        i0 = _mm256_add_ps(i0, _mm256_mul_ps(lane(h0, r), e));
        i1 = _mm256_add_ps(i1, _mm256_mul_ps(lane(h1, r), e));
        if tmpl.rotation {
            i2 = _mm256_add_ps(i2, _mm256_mul_ps(lane(h2, r), e));
        }
    }
    let inc2 = if tmpl.rotation {
        -reduce_lanes(i2)
    } else {
        0.0
    };
    (
        sum,
        reduce_lanes(rr),
        [-reduce_lanes(i0), -reduce_lanes(i1), inc2],
    )
}

/// The samples of one iterate off the block's fast path, into `vals` with `ok` (1.0 where a
/// point takes part; returns their number): a translation-only block that overhangs the
/// border (or whose template lacks points) masked per slot, the grid's shared weights, or
/// per point (rotated, or other patterns). `inside`: the whole disc is in the image.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sample_points(
    img: &ImageF32,
    tmpl: &Template,
    lay: &Layout,
    grid: Option<&Grid>,
    t: [f32; 2],
    cs: [f32; 2],
    inside: bool,
    vals: &mut [f32; SLOTS],
    ok: &mut [f32; SLOTS],
) -> usize {
    let n = lay.n;
    let upright = cs == [1.0, 0.0];
    if upright && lay.block {
        let mut buf = [0.0f32; SPAN * SPAN];
        let (fx, fy) = gather_block(img, lay.first_at(t), &mut buf);
        sample_block_in(&buf, 0, SPAN, fx, fy, vals);
        let nv = border_mask(img, lay, t, &tmpl.valid, ok);
        for (v, m) in vals.iter_mut().zip(ok.iter()) {
            *v *= m;
        }
        nv
    } else if let (true, true, Some(g)) = (inside, upright, grid) {
        let [x, y] = lay.first_at(t);
        let (ix, iy) = (x.floor(), y.floor());
        let (b, fx, fy) = (iy as usize * img.width + ix as usize, x - ix, y - iy);
        let w = img.width;
        let d = &img.data;
        for (v, off) in vals[..n].iter_mut().zip(&g.off[..n]) {
            let k = (b as isize + off) as usize;
            let (a, bb, c, e) = (d[k], d[k + 1], d[k + w], d[k + w + 1]);
            let top = a + fx * (bb - a);
            let bot = c + fx * (e - c);
            *v = top + fy * (bot - top);
        }
        ok[..n].fill(1.0);
        n
    } else {
        let (c, s) = (cs[0], cs[1]);
        let mut cnt = 0;
        for i in 0..n {
            let q = lay.q[i];
            let x = c * q[0] - s * q[1] + t[0];
            let y = s * q[0] + c * q[1] + t[1];
            if tmpl.valid[i] != 0.0 && (inside || img.contains(x, y, BORDER)) {
                vals[i] = img.interp(x, y);
                ok[i] = 1.0;
                cnt += 1;
            } else {
                vals[i] = 0.0;
                ok[i] = 0.0;
            }
        }
        cnt
    }
}

/// Aligns `tmpl` (on the old image, at the layout's offsets) into `img`, refining the warp
/// (`t`: position, `cs`: cos/sin of the rotation) by up to `max_iterations` Gauss–Newton steps
/// and keeping the iterate with the smallest mean squared residual (inverse-compositional steps
/// are not guaranteed to descend). `false` if tracking failed.
#[inline(always)]
fn align_level<const AVX2: bool>(
    img: &ImageF32,
    tmpl: &Template,
    lay: &Layout,
    grid: Option<&Grid>,
    t: &mut [f32; 2],
    cs: &mut [f32; 2],
    p: &TrackParams,
) -> bool {
    let mut vals = [0.0f32; SLOTS];
    let mut ok = [0.0f32; SLOTS];
    let mut best = (f32::INFINITY, *t, *cs);
    let complete = tmpl.nv == lay.npat;
    for it in 0..=p.max_iterations {
        let (c, s) = (cs[0], cs[1]);
        // When the whole disc is inside, no point needs a bounds test.
        let inside = complete && img.contains(t[0], t[1], BORDER + lay.radius);
        let upright = *cs == [1.0, 0.0];
        let (nv, (sum, r2, inc)) = if inside && upright && lay.block {
            // translation only (the coarse levels, or no rotation): the block, row-wise
            let (k, fx, fy) = block_base(img, lay.first_at(*t));
            let step = block_step::<AVX2>(&img.data, k, img.width, [fx, fy], lay, tmpl);
            (lay.npat, step)
        } else {
            let nv = sample_points(img, tmpl, lay, grid, *t, *cs, inside, &mut vals, &mut ok);
            (nv, residual_step(&vals, &ok, nv, tmpl))
        };
        let r2 = r2 / nv as f32;
        let positive = sum > f32::EPSILON;
        if 2 * nv <= lay.npat || !positive {
            if it == 0 {
                return false;
            }
            break;
        }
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
        let (vx, vy);
        if th == 0.0 {
            // translation only: exp is the identity on the rotation
            (vx, vy) = (inc[0], inc[1]);
            t[0] += c * vx - s * vy;
            t[1] += s * vx + c * vy;
        } else {
            let (sn, cn) = th.sin_cos();
            let (a, b) = if th.abs() < 1e-4 {
                (1.0 - th * th / 6.0, 0.5 * th)
            } else {
                (sn / th, (1.0 - cn) / th)
            };
            vx = a * inc[0] - b * inc[1];
            vy = b * inc[0] + a * inc[1];
            t[0] += c * vx - s * vy;
            t[1] += s * vx + c * vy;
            *cs = [c * cn - s * sn, s * cn + c * sn];
        }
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
    let lay = Layout::new(pattern);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { track_avx2(old, new, p_old, guess, &lay, p) };
    }
    track_impl::<false>(old, new, p_old, guess, &lay, p)
}

#[inline(always)]
fn track_impl<const AVX2: bool>(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    lay: &Layout,
    p: &TrackParams,
) -> Option<[f32; 2]> {
    let top = p.levels.min(old.levels.len() - 1).min(new.levels.len() - 1);
    let sc = 1.0 / (1u32 << top) as f32;
    let mut t = [guess[0] * sc, guess[1] * sc];
    let mut cs = [1.0f32, 0.0];
    let mut tmpl = Template::empty();
    for l in (0..=top).rev() {
        if l < top {
            t = [t[0] * 2.0, t[1] * 2.0];
        }
        let sc = 1.0 / (1u32 << l) as f32;
        let po = [p_old[0] * sc, p_old[1] * sc];
        let (wo, wn) = (old.levels[l].width, new.levels[l].width);
        let g_old = lay.grid.map(|g| g.for_width(lay.n, wo));
        if !tmpl.fill::<AVX2>(
            &old.levels[l],
            po,
            lay,
            g_old.as_ref(),
            l < p.rotation_levels,
        ) {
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
        let g_new = match (lay.grid, &g_old) {
            (Some(_), Some(go)) if wn == wo => Some(*go),
            (Some(g), _) => Some(g.for_width(lay.n, wn)),
            _ => None,
        };
        if !align_level::<AVX2>(
            &new.levels[l],
            &tmpl,
            lay,
            g_new.as_ref(),
            &mut t,
            &mut cs,
            p,
        ) {
            return None;
        }
    }
    Some(t)
}

/// Asks the cache for the pixels a track around `p` (level-0 px) reads on the finest
/// `levels + 1` levels of `pyr`: the patch's rows with a few pixels' slack. Waiting for these
/// loads is part of a track's time (a 752-px f32 row is 3 kB, so every patch row is its own
/// cache line; a track runs faster with its pixels in cache than in a frame), and hinting the
/// next job's while this one runs hides some of it. A hint only: the results do not change.
#[inline]
pub fn prefetch_patch(pyr: &Pyramid, p: [f32; 2], levels: usize) {
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (pyr, p, levels);
    #[cfg(target_arch = "x86_64")]
    for (l, img) in pyr.levels.iter().enumerate().take(levels + 1) {
        let s = 1.0 / (1u32 << l) as f32;
        let (x, y) = (p[0] * s, p[1] * s);
        if !img.contains(x, y, PREFETCH_HALF + 1.0) {
            continue;
        }
        let (x0, y0) = ((x - PREFETCH_HALF) as usize, (y - PREFETCH_HALF) as usize);
        let rows = 2 * PREFETCH_HALF as usize + 1;
        for r in y0..y0 + rows {
            let row = &img.data[r * img.width + x0..];
            for k in [0, rows - 1] {
                // SAFETY: a prefetch is a hint that never faults; the address is inside `row`.
                unsafe {
                    std::arch::x86_64::_mm_prefetch(
                        row[k..].as_ptr().cast::<i8>(),
                        std::arch::x86_64::_MM_HINT_T0,
                    );
                }
            }
        }
    }
}

/// Half the side of the square [`prefetch_patch`] hints (px per level): the 8×8 block's 4.5
/// px and a little motion.
const PREFETCH_HALF: f32 = 6.0;

/// [`track`] forward, then back from the result (starting at `result − (guess − p_old)`, on
/// only the coarse levels needed to cover how far the forward track moved from its guess, see
/// [`BACK_REACH_PX`]; tracking 1.91 → 1.55 ms per bench frame); the track is kept if the round
/// trip lands within `max_recovered_dist2` of `p_old`.
pub fn track_fb(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    pattern: &[[f32; 2]],
    p: &TrackParams,
) -> Option<[f32; 2]> {
    track_fb_layout(old, new, p_old, guess, &Layout::new(pattern), p)
}

/// [`track_fb`] with the pattern's [`Layout`] built once.
pub fn track_fb_layout(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    lay: &Layout,
    p: &TrackParams,
) -> Option<[f32; 2]> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { track_fb_avx2(old, new, p_old, guess, lay, p) };
    }
    track_fb_impl::<false>(old, new, p_old, guess, lay, p)
}

#[inline(always)]
fn track_fb_impl<const AVX2: bool>(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    lay: &Layout,
    p: &TrackParams,
) -> Option<[f32; 2]> {
    let fwd = track_impl::<AVX2>(old, new, p_old, guess, lay, p)?;
    let back_guess = [
        fwd[0] - (guess[0] - p_old[0]),
        fwd[1] - (guess[1] - p_old[1]),
    ];
    // The way back starts as far from its answer as the way there ended from its guess: the
    // coarse levels are needed only to cover that distance (BACK_REACH_PX per level).
    let (ex, ey) = (fwd[0] - guess[0], fwd[1] - guess[1]);
    let reach = (ex * ex + ey * ey).sqrt() / BACK_REACH_PX;
    let mut back_levels = 0;
    while back_levels < p.levels && reach >= (1u32 << back_levels) as f32 {
        back_levels += 1;
    }
    let pb = TrackParams {
        levels: back_levels,
        ..*p
    };
    let back = track_impl::<AVX2>(new, old, fwd, back_guess, lay, &pb)?;
    let (dx, dy) = (back[0] - p_old[0], back[1] - p_old[1]);
    (dx * dx + dy * dy < p.max_recovered_dist2).then_some(fwd)
}

// The same code compiled for AVX2 (wider vectors for the 64-slot loops, and the block's
// iterate in registers, `block_step_avx2`), chosen at run time. Neither build fuses
// multiply-adds and both sum in the same order: results are bit for bit the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn track_avx2(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    lay: &Layout,
    p: &TrackParams,
) -> Option<[f32; 2]> {
    track_impl::<true>(old, new, p_old, guess, lay, p)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn track_fb_avx2(
    old: &Pyramid,
    new: &Pyramid,
    p_old: [f32; 2],
    guess: [f32; 2],
    lay: &Layout,
    p: &TrackParams,
) -> Option<[f32; 2]> {
    track_fb_impl::<true>(old, new, p_old, guess, lay, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn noise_image(w: usize, h: usize, seed: u64) -> ImageF32 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut img = ImageF32::new(w, h);
        // smooth-ish texture: sum of a few random sinusoids plus noise
        let waves: Vec<[f32; 4]> = (0..6)
            .map(|_| {
                [
                    rng.random_range(0.05..0.4),
                    rng.random_range(0.05..0.4),
                    rng.random_range(0.0..std::f32::consts::TAU),
                    rng.random_range(10.0..30.0),
                ]
            })
            .collect();
        for y in 0..h {
            for x in 0..w {
                let mut v = 100.0;
                for wv in &waves {
                    v += wv[3] * (wv[0] * x as f32 + wv[1] * y as f32 + wv[2]).sin();
                }
                img.data[y * w + x] = v + rng.random_range(-2.0..2.0);
            }
        }
        img
    }

    /// The block and shared-weight grid layouts equal per-point bilinear sampling: templates
    /// and aligned positions agree to f32 rounding; Pattern51 takes the block, Pattern52 the
    /// grid and Pattern50 neither.
    /// The prefetch hint reads no index outside the image, wherever the point is: inside, on
    /// every border band, outside and not finite (a slice out of range would panic).
    #[test]
    fn prefetch_stays_inside_every_level() {
        for (w, h) in [(40, 30), (41, 17), (15, 15), (3, 3)] {
            let pyr = Pyramid::from_f32(noise_image(w, h, 7), 3);
            let mut pts = vec![[f32::NAN, 5.0], [5.0, f32::INFINITY], [-1e9, 1e9]];
            // quarter-pixel steps land on the band edges exactly
            for y in -12..=4 * h as i32 + 12 {
                for x in -12..=4 * w as i32 + 12 {
                    pts.push([x as f32 * 0.25, y as f32 * 0.25]);
                }
            }
            for p in pts {
                prefetch_patch(&pyr, p, 3);
            }
        }
    }

    #[test]
    fn fast_layouts_equal_per_point_sampling() {
        let img = noise_image(120, 90, 3);
        let moved = noise_image(120, 90, 3);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for pat in [Pattern::Pattern51, Pattern::Pattern52] {
            let pattern = pat.points();
            let fast = Layout::new(&pattern);
            let plain = Layout::build(&pattern, false);
            assert_eq!(fast.block, pat == Pattern::Pattern51);
            assert_eq!(fast.grid.is_some(), pat == Pattern::Pattern52);
            let g = fast.grid.map(|g| g.for_width(fast.n, 120));
            for _ in 0..200 {
                let p = [rng.random_range(12.0..108.0), rng.random_range(12.0..78.0)];
                for rotation in [false, true] {
                    let a = Template::new(&img, p, &fast, g.as_ref(), rotation).unwrap();
                    let b = Template::new(&img, p, &plain, None, rotation).unwrap();
                    assert_eq!(a.nv, b.nv);
                    // H⁻¹Jᵀ rows come from differences of large sums: compare on their scale
                    let scale = b.hj.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
                    for (i, &k) in fast.slot_of[..pattern.len()].iter().enumerate() {
                        assert!((a.d[k] - b.d[i]).abs() < 1e-4 * b.d[i].abs().max(1.0));
                        for r in 0..3 {
                            let tol = 1e-3 * scale;
                            assert!((a.hj[r][k] - b.hj[r][i]).abs() < tol);
                        }
                    }
                    let start = [
                        p[0] + rng.random_range(-1.0..1.0),
                        p[1] + rng.random_range(-1.0..1.0),
                    ];
                    let params = TrackParams {
                        levels: 0,
                        max_iterations: 5,
                        convergence_eps: 0.0,
                        rotation_levels: 0,
                        max_recovered_dist2: 0.04,
                    };
                    let (mut ta, mut ca) = (start, [1.0f32, 0.0]);
                    let (mut tb, mut cb) = (start, [1.0f32, 0.0]);
                    let ra = align_level::<false>(
                        &moved,
                        &a,
                        &fast,
                        g.as_ref(),
                        &mut ta,
                        &mut ca,
                        &params,
                    );
                    let rb =
                        align_level::<false>(&moved, &b, &plain, None, &mut tb, &mut cb, &params);
                    assert_eq!(ra, rb);
                    if ra {
                        assert!((ta[0] - tb[0]).abs() < 1e-3 && (ta[1] - tb[1]).abs() < 1e-3);
                    }
                }
            }
        }
        let l50 = Layout::new(&Pattern::Pattern50.points());
        assert!(!l50.block && l50.grid.is_none());
    }

    /// The block's template and iterate in AVX2 registers give the portable form's template,
    /// sum, `rᵀr` and step bit for bit, with and without rotation, and so does a whole track.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn block_step_avx2_equals_portable_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let lay = Layout::new(&Pattern::Pattern51.points());
        let img = noise_image(90, 70, 4);
        let moved = noise_image(90, 70, 8);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let bits = |x: (f32, f32, [f32; 3])| [x.0, x.1, x.2[0], x.2[1], x.2[2]].map(f32::to_bits);
        for i in 0..500 {
            let p = [rng.random_range(8.0..80.0), rng.random_range(8.0..60.0)];
            let tmpl = Template::new(&img, p, &lay, None, i % 2 == 0).unwrap();
            let mut simd = Template::empty();
            assert!(simd.fill::<true>(&img, p, &lay, None, tmpl.rotation));
            let all = |t: &Template| {
                let rows = [t.valid, t.d, t.hj[0], t.hj[1], t.hj[2]];
                (t.nv, rows.map(|r| r.map(f32::to_bits)))
            };
            assert!(all(&simd) == all(&tmpl), "template at {p:?}");
            let q = [
                p[0] + rng.random_range(-1.0..1.0),
                p[1] + rng.random_range(-1.0..1.0),
            ];
            let (k, fx, fy) = block_base(&moved, lay.first_at(q));
            let d = &moved.data;
            let portable = block_step::<false>(d, k, moved.width, [fx, fy], &lay, &tmpl);
            // SAFETY: the CPU has AVX2 (checked above).
            let simd = unsafe { block_step_avx2(d, k, moved.width, [fx, fy], &lay, &tmpl) };
            assert_eq!(bits(portable), bits(simd), "{portable:?} against {simd:?}");
            assert!(portable.2[0] != 0.0 && (portable.2[2] != 0.0) == tmpl.rotation);
        }
        let (old, new) = (Pyramid::from_f32(img, 2), Pyramid::from_f32(moved, 2));
        let prm = TrackParams {
            levels: 2,
            max_iterations: 5,
            convergence_eps: 0.01,
            rotation_levels: 1,
            max_recovered_dist2: 0.04,
        };
        for _ in 0..300 {
            let p = [rng.random_range(3.0..87.0), rng.random_range(3.0..67.0)];
            let g = [
                p[0] + rng.random_range(-2.0..2.0),
                p[1] + rng.random_range(-2.0..2.0),
            ];
            let a = track_fb_impl::<false>(&old, &new, p, g, &lay, &prm);
            // SAFETY: the CPU has AVX2 (checked above).
            let b = unsafe { track_fb_avx2(&old, &new, p, g, &lay, &prm) };
            assert_eq!(
                a.map(|v| v.map(f32::to_bits)),
                b.map(|v| v.map(f32::to_bits))
            );
        }
    }

    /// Near the border, where the block overhangs the image, the masked block gives what
    /// per-point sampling does: the same points take part (also wherever a point crosses the
    /// border test), their templates agree to f32 rounding, and so do the aligned positions,
    /// on an image barely larger than a patch too.
    #[test]
    fn overhanging_blocks_equal_per_point_sampling() {
        let pattern = Pattern::Pattern51.points();
        let fast = Layout::new(&pattern);
        let plain = Layout::build(&pattern, false);
        assert!(fast.block);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut overhanging, mut partial) = (0, 0);
        for (w, h) in [(60, 45), (13, 11)] {
            let img = noise_image(w, h, 5);
            let moved = noise_image(w, h, 5);
            for _ in 0..3000 {
                let p = [
                    rng.random_range(-1.0..w as f32),
                    rng.random_range(-1.0..h as f32),
                ];
                if !img.contains(p[0], p[1], BORDER) {
                    continue;
                }
                let rotation = rng.random_bool(0.5);
                let a = Template::new(&img, p, &fast, None, rotation);
                let b = Template::new(&img, p, &plain, None, rotation);
                assert_eq!(a.is_some(), b.is_some(), "template at {p:?}");
                let (Some(a), Some(b)) = (a, b) else {
                    continue;
                };
                if img.contains(p[0], p[1], BORDER + fast.radius) {
                    continue;
                }
                overhanging += 1;
                partial += (b.nv < pattern.len()) as usize;
                assert_eq!(a.nv, b.nv, "points taking part at {p:?}");
                let scale = b.hj.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
                for (i, &k) in fast.slot_of[..pattern.len()].iter().enumerate() {
                    assert_eq!(a.valid[k], b.valid[i], "point {i} at {p:?}");
                    assert!((a.d[k] - b.d[i]).abs() < 1e-4 * b.d[i].abs().max(1.0));
                    for r in 0..3 {
                        assert!((a.hj[r][k] - b.hj[r][i]).abs() < 1e-3 * scale);
                    }
                }
                // Starting half a pixel or more off, the iterates cross the border test.
                let start = [
                    p[0] + rng.random_range(-1.5..1.5),
                    p[1] + rng.random_range(-1.5..1.5),
                ];
                if !moved.contains(start[0], start[1], BORDER) {
                    continue;
                }
                let params = TrackParams {
                    levels: 0,
                    max_iterations: 5,
                    convergence_eps: 0.0,
                    rotation_levels: 0,
                    max_recovered_dist2: 0.04,
                };
                let (mut ta, mut ca) = (start, [1.0f32, 0.0]);
                let (mut tb, mut cb) = (start, [1.0f32, 0.0]);
                let ra = align_level::<false>(&moved, &a, &fast, None, &mut ta, &mut ca, &params);
                let rb = align_level::<false>(&moved, &b, &plain, None, &mut tb, &mut cb, &params);
                assert_eq!(ra, rb, "alignment from {start:?}");
                if ra {
                    let d = (ta[0] - tb[0]).abs().max((ta[1] - tb[1]).abs());
                    assert!(d < 1e-3, "{ta:?} against {tb:?}");
                }
            }
        }
        // the border cases were met, with points outside
        assert!(
            overhanging > 500 && partial > 200,
            "{overhanging} {partial}"
        );
    }
}
