//! FAST-9 corners (segment test on the 16-pixel Bresenham circle of radius 3) and the
//! per-cell best-corner search with a threshold cascade.

use crate::image::ImageF32;

/// The circle, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// Whether a 16-bit circular mask has 9 consecutive set bits.
#[inline(always)]
fn has_arc9(mask: u32) -> bool {
    let mut m = mask | (mask << 16);
    // After k steps, bit i is set iff bits i..=i+k all are.
    let mut r = m;
    for _ in 0..8 {
        m >>= 1;
        r &= m;
    }
    r & 0xffff != 0
}

/// Largest `min` over 9-arcs of the values (the threshold up to which the arc survives).
#[inline]
fn best_arc_min(d: &[f32; 16]) -> f32 {
    let mut best = f32::NEG_INFINITY;
    for s in 0..16 {
        let mut m = f32::INFINITY;
        for k in 0..9 {
            m = m.min(d[(s + k) & 15]);
        }
        best = best.max(m);
    }
    best
}

/// Precomputed circle offsets for one image width.
#[derive(Clone, Debug, Default)]
pub struct Fast {
    offsets: [isize; 16],
    width: usize,
}

impl Fast {
    /// Offsets for images of `width` pixels per row.
    pub fn new(width: usize) -> Self {
        let mut offsets = [0isize; 16];
        for (o, &(dx, dy)) in offsets.iter_mut().zip(CIRCLE.iter()) {
            *o = dy as isize * width as isize + dx as isize;
        }
        Self { offsets, width }
    }

    /// FAST-9 score of pixel `i` (row-major index, ≥ 3 px from every border) at threshold `t`:
    /// `None` if not a corner, else the largest threshold at which it still is one (> `t`).
    #[inline(always)]
    pub fn score(&self, img: &[f32], i: usize, t: f32) -> Option<f32> {
        let p = img[i];
        let at = |k: usize| img[(i as isize + self.offsets[k]) as usize];
        // Any 9-arc contains at least two of the four compass points.
        let (c0, c4, c8, c12) = (at(0), at(4), at(8), at(12));
        let hi = p + t;
        let lo = p - t;
        let nb = (c0 > hi) as u32 + (c4 > hi) as u32 + (c8 > hi) as u32 + (c12 > hi) as u32;
        let nd = (c0 < lo) as u32 + (c4 < lo) as u32 + (c8 < lo) as u32 + (c12 < lo) as u32;
        if nb < 2 && nd < 2 {
            return None;
        }
        let mut v = [0.0f32; 16];
        let (mut mb, mut md) = (0u32, 0u32);
        for (k, vk) in v.iter_mut().enumerate() {
            let c = at(k);
            *vk = c - p;
            mb |= ((c > hi) as u32) << k;
            md |= ((c < lo) as u32) << k;
        }
        let mut best = None;
        if nb >= 2 && has_arc9(mb) {
            best = Some(best_arc_min(&v));
        }
        if nd >= 2 && has_arc9(md) {
            for x in v.iter_mut() {
                *x = -*x;
            }
            let s = best_arc_min(&v);
            best = Some(best.map_or(s, |b: f32| b.max(s)));
        }
        best
    }

    /// The best FAST-9 corner in the rectangle `[x0, x1) × [y0, y1)` (clipped to 3 px from the
    /// border), trying the thresholds in order until one finds a corner: `(x, y, score)`.
    pub fn best_in_cell(
        &self,
        img: &ImageF32,
        rect: (usize, usize, usize, usize),
        thresholds: &[f32],
    ) -> Option<(usize, usize, f32)> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { self.best_in_cell_avx2(img, rect, thresholds) };
        }
        self.best_in_cell_impl(img, rect, thresholds)
    }

    // The same code compiled for AVX2 (the compass pre-test runs 8 pixels a step).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn best_in_cell_avx2(
        &self,
        img: &ImageF32,
        rect: (usize, usize, usize, usize),
        thresholds: &[f32],
    ) -> Option<(usize, usize, f32)> {
        self.best_in_cell_impl(img, rect, thresholds)
    }

    #[inline(always)]
    fn best_in_cell_impl(
        &self,
        img: &ImageF32,
        (x0, y0, x1, y1): (usize, usize, usize, usize),
        thresholds: &[f32],
    ) -> Option<(usize, usize, f32)> {
        debug_assert_eq!(img.width, self.width);
        let x0 = x0.max(3);
        let y0 = y0.max(3);
        let x1 = x1.min(img.width.saturating_sub(3));
        let y1 = y1.min(img.height.saturating_sub(3));
        if x0 >= x1 || y0 >= y1 {
            return None;
        }
        let w = img.width;
        let d = &img.data;
        const CHUNK: usize = 32;
        for &t in thresholds {
            let mut best: Option<(usize, usize, f32)> = None;
            for y in y0..y1 {
                let row = y * w;
                let mut xs = x0;
                while xs < x1 {
                    let m = (x1 - xs).min(CHUNK);
                    // The compass pre-test of `score` (two of the four compass points beyond
                    // the threshold, one side), branch-free over the chunk.
                    let i0 = row + xs;
                    let p = &d[i0..i0 + m];
                    let n = &d[i0 - 3 * w..i0 - 3 * w + m];
                    let s = &d[i0 + 3 * w..i0 + 3 * w + m];
                    let e = &d[i0 + 3..i0 + 3 + m];
                    let wst = &d[i0 - 3..i0 - 3 + m];
                    let mut cand = [false; CHUNK];
                    for k in 0..m {
                        let (hi, lo) = (p[k] + t, p[k] - t);
                        let nb = (n[k] > hi) as u8
                            + (e[k] > hi) as u8
                            + (s[k] > hi) as u8
                            + (wst[k] > hi) as u8;
                        let nd = (n[k] < lo) as u8
                            + (e[k] < lo) as u8
                            + (s[k] < lo) as u8
                            + (wst[k] < lo) as u8;
                        cand[k] = nb >= 2 || nd >= 2;
                    }
                    for (k, &c) in cand[..m].iter().enumerate() {
                        if c && let Some(sc) = self.score(d, i0 + k, t)
                            && best.is_none_or(|b| sc > b.2)
                        {
                            best = Some((xs + k, y, sc));
                        }
                    }
                    xs += m;
                }
            }
            if best.is_some() {
                return best;
            }
        }
        None
    }
}
