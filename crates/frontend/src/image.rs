//! f32 images, Gaussian pyramids and bilinear sampling with gradients.
//!
//! Pixel coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down. Level
//! `l + 1` of a pyramid samples level `l` at even pixels, so a point at `p` on level 0 sits at
//! `p / 2^l` on level `l`.

use measurement::{GrayImage, Pixels};

/// A row-major f32 image (stride = width).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageF32 {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `width * height` values.
    pub data: Vec<f32>,
}

/// Value and gradient of a bilinearly interpolated image at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Interpolated intensity.
    pub v: f32,
    /// ∂v/∂x of the bilinear interpolant.
    pub gx: f32,
    /// ∂v/∂y of the bilinear interpolant.
    pub gy: f32,
}

impl ImageF32 {
    /// A zero image.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Resizes (keeping the allocation when it is large enough); contents unspecified.
    pub fn resize(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(width * height, 0.0);
    }

    /// Pixel (x, y); panics out of range.
    #[inline(always)]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Whether (x, y) lies at least `margin` px inside the area where bilinear sampling is
    /// defined (`[0, w-1] × [0, h-1]`). Non-finite coordinates are outside.
    #[inline(always)]
    pub fn contains(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= margin
            && y >= margin
            && x <= self.width as f32 - 1.0 - margin
            && y <= self.height as f32 - 1.0 - margin
    }

    #[inline(always)]
    fn corners(&self, x: f32, y: f32) -> (usize, f32, f32) {
        // Callers guarantee 0 ≤ x ≤ w-1, 0 ≤ y ≤ h-1; clamp so that x = w-1 still has a right
        // neighbour (with weight 0).
        let ix = (x as usize).min(self.width.saturating_sub(2));
        let iy = (y as usize).min(self.height.saturating_sub(2));
        (iy * self.width + ix, x - ix as f32, y - iy as f32)
    }

    /// Bilinear value at (x, y); requires `contains(x, y, 0.0)` and an image of at least 2×2.
    #[inline(always)]
    pub fn interp(&self, x: f32, y: f32) -> f32 {
        let (i, fx, fy) = self.corners(x, y);
        let d = &self.data[i..i + self.width + 2];
        let (a, b) = (d[0], d[1]);
        let (c, e) = (d[self.width], d[self.width + 1]);
        let top = a + fx * (b - a);
        let bot = c + fx * (e - c);
        top + fy * (bot - top)
    }

    /// Bilinear value and its gradient at (x, y); requires `contains(x, y, 0.0)`.
    #[inline(always)]
    pub fn interp_grad(&self, x: f32, y: f32) -> Sample {
        let (i, fx, fy) = self.corners(x, y);
        let d = &self.data[i..i + self.width + 2];
        let (a, b) = (d[0], d[1]);
        let (c, e) = (d[self.width], d[self.width + 1]);
        let top = a + fx * (b - a);
        let bot = c + fx * (e - c);
        Sample {
            v: top + fy * (bot - top),
            gx: (b - a) + fy * ((e - c) - (b - a)),
            gy: bot - top,
        }
    }

    /// Fills from an 8- or 16-bit image; 16-bit values are multiplied by `u16_scale`.
    /// The caller has checked the buffer length.
    pub fn set_from(&mut self, img: &GrayImage, u16_scale: f32) {
        self.resize(img.width as usize, img.height as usize);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { convert_avx2(&mut self.data, &img.pixels, u16_scale) };
        }
        convert(&mut self.data, &img.pixels, u16_scale)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn convert_avx2(d: &mut [f32], p: &Pixels, u16_scale: f32) {
    convert(d, p, u16_scale)
}

#[inline(always)]
fn convert(dst: &mut [f32], p: &Pixels, u16_scale: f32) {
    match p {
        Pixels::U8(p) => {
            for (d, &s) in dst.iter_mut().zip(p) {
                *d = s as f32;
            }
        }
        Pixels::U16(p) => {
            for (d, &s) in dst.iter_mut().zip(p) {
                *d = s as f32 * u16_scale;
            }
        }
    }
}

/// Size of the next pyramid level: half, rounded up (so odd sizes keep their last pixel).
#[inline]
pub fn half_size(n: usize) -> usize {
    n.div_ceil(2)
}

/// Index reflection without repeating the edge (OpenCV's BORDER_REFLECT_101), for `i` in
/// `[-2, n + 1]` and `n ≥ 3`.
#[inline(always)]
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    r.clamp(0, n - 1) as usize
}

/// `dst` = `src` blurred with the separable binomial kernel [1 4 6 4 1]/16 and subsampled 2×
/// (dst(x, y) is centred on src(2x, 2y)); `tmp` is scratch. Any size ≥ 1×1.
pub fn pyr_down(src: &ImageF32, dst: &mut ImageF32, tmp: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { pyr_down_avx2(src, dst, tmp) };
    }
    pyr_down_impl(src, dst, tmp)
}

// The same code compiled for AVX2 (no fused multiply-adds, same order: the same results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pyr_down_avx2(src: &ImageF32, dst: &mut ImageF32, tmp: &mut Vec<f32>) {
    pyr_down_impl(src, dst, tmp)
}

#[inline(always)]
fn pyr_down_impl(src: &ImageF32, dst: &mut ImageF32, tmp: &mut Vec<f32>) {
    let (w, h) = (src.width, src.height);
    let (w2, h2) = (half_size(w), half_size(h));
    dst.resize(w2, h2);
    if w < 3 || h < 3 {
        // Too small to filter: plain subsampling.
        for y in 0..h2 {
            for x in 0..w2 {
                dst.data[y * w2 + x] = src.at((2 * x).min(w - 1), (2 * y).min(h - 1));
            }
        }
        return;
    }
    tmp.resize(2 * w, 0.0);
    for y in 0..h2 {
        down_row(&src.data, w, h, y, &mut dst.data[y * w2..y * w2 + w2], tmp);
    }
}

/// Level 0 from an 8/16-bit image and level 1 from it in one sweep: each row of level 1 is
/// filtered right after the level-0 rows it needs are converted, while they are in cache.
/// The same values as [`ImageF32::set_from`] then [`pyr_down`].
#[inline(always)]
fn set_and_down_impl(
    img: &GrayImage,
    u16_scale: f32,
    l0: &mut ImageF32,
    l1: &mut ImageF32,
    tmp: &mut Vec<f32>,
) {
    let (w, h) = (img.width as usize, img.height as usize);
    l0.resize(w, h);
    if w < 3 || h < 3 {
        convert(&mut l0.data, &img.pixels, u16_scale);
        pyr_down_impl(l0, l1, tmp);
        return;
    }
    let (w2, h2) = (half_size(w), half_size(h));
    l1.resize(w2, h2);
    tmp.resize(2 * w, 0.0);
    let mut done = 0; // level-0 rows converted
    for y in 0..h2 {
        // rows 2y-2 … 2y+2, reflected inside [0, h)
        let end = (2 * y + 3).min(h);
        if end > done {
            convert_rows(
                &mut l0.data[done * w..end * w],
                &img.pixels,
                done * w,
                u16_scale,
            );
            done = end;
        }
        down_row(&l0.data, w, h, y, &mut l1.data[y * w2..y * w2 + w2], tmp);
    }
    if done < h {
        convert_rows(
            &mut l0.data[done * w..h * w],
            &img.pixels,
            done * w,
            u16_scale,
        );
    }
}

/// Converts the pixels `start..start + dst.len()` of `p`.
#[inline(always)]
fn convert_rows(dst: &mut [f32], p: &Pixels, start: usize, u16_scale: f32) {
    let n = dst.len();
    match p {
        Pixels::U8(p) => {
            for (d, &s) in dst.iter_mut().zip(&p[start..start + n]) {
                *d = s as f32;
            }
        }
        Pixels::U16(p) => {
            for (d, &s) in dst.iter_mut().zip(&p[start..start + n]) {
                *d = s as f32 * u16_scale;
            }
        }
    }
}

/// Row `y` of the next level (`out`, `half_size(w)` values) from the `w × h` image `src`
/// (`w, h ≥ 3`): the vertical pass of [1 4 6 4 1]/16 over rows 2y-2 … 2y+2 into `tmp` (one row,
/// written de-interleaved: the even columns, then the odd ones, so that the horizontal pass
/// reads contiguous values), then the horizontal pass with 2× subsampling.
#[inline(always)]
fn down_row(src: &[f32], w: usize, h: usize, y: usize, out: &mut [f32], tmp: &mut [f32]) {
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    let w2 = half_size(w);
    let ne = w2;
    let (line, deint) = tmp[..2 * w].split_at_mut(w);
    let cy = 2 * y as isize;
    let rows = [
        reflect(cy - 2, h),
        reflect(cy - 1, h),
        reflect(cy, h),
        reflect(cy + 1, h),
        reflect(cy + 2, h),
    ];
    let r0 = &src[rows[0] * w..rows[0] * w + w];
    let r1 = &src[rows[1] * w..rows[1] * w + w];
    let r2 = &src[rows[2] * w..rows[2] * w + w];
    let r3 = &src[rows[3] * w..rows[3] * w + w];
    let r4 = &src[rows[4] * w..rows[4] * w + w];
    let rows = r0.iter().zip(r1).zip(r2).zip(r3).zip(r4);
    for (l, ((((a, b), c), d), e)) in line.iter_mut().zip(rows) {
        *l = K[0] * (a + e) + K[1] * (b + d) + K[2] * c;
    }
    let (ev, od) = deint.split_at_mut(ne);
    for ((e, o), pair) in ev.iter_mut().zip(od.iter_mut()).zip(line.chunks_exact(2)) {
        *e = pair[0];
        *o = pair[1];
    }
    if w % 2 == 1 {
        ev[ne - 1] = line[w - 1];
    }
    let (ev, od) = (&*ev, &*od);
    // dst(x) = K0 (e[x-1] + e[x+1]) + K1 (o[x-1] + o[x]) + K2 e[x], with e/o the even/odd
    // columns (src columns 2x-2 … 2x+2). Interior: 2x-2 ≥ 0 and 2x+2 ≤ w-1.
    let x_lo = 1usize.min(w2);
    let x_hi = ((w - 3) / 2).min(w2 - 1);
    let at = |c: isize| -> f32 {
        let c = reflect(c, w);
        if c.is_multiple_of(2) {
            ev[c / 2]
        } else {
            od[c / 2]
        }
    };
    let edge = |x: usize| -> f32 {
        let c = 2 * x as isize;
        let mut s = 0.0;
        for (k, kv) in K.iter().enumerate() {
            s += kv * at(c + k as isize - 2);
        }
        s
    };
    for (x, o) in out.iter_mut().enumerate().take(x_lo) {
        *o = edge(x);
    }
    if x_lo <= x_hi {
        let m = x_hi + 1 - x_lo;
        let e0 = &ev[x_lo - 1..x_lo - 1 + m];
        let e1 = &ev[x_lo..x_lo + m];
        let e2 = &ev[x_lo + 1..x_lo + 1 + m];
        let o0 = &od[x_lo - 1..x_lo - 1 + m];
        let o1 = &od[x_lo..x_lo + m];
        let dst = &mut out[x_lo..x_lo + m];
        let cols = e0.iter().zip(e1).zip(e2).zip(o0).zip(o1);
        for (o, ((((a, c), e), b), d)) in dst.iter_mut().zip(cols) {
            *o = K[0] * (a + e) + K[1] * (b + d) + K[2] * c;
        }
    }
    for (x, o) in out.iter_mut().enumerate().skip((x_hi + 1).max(x_lo)) {
        *o = edge(x);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn set_and_down_avx2(
    img: &GrayImage,
    u16_scale: f32,
    l0: &mut ImageF32,
    l1: &mut ImageF32,
    tmp: &mut Vec<f32>,
) {
    set_and_down_impl(img, u16_scale, l0, l1, tmp)
}

/// [`set_and_down_impl`], for AVX2 when the CPU has it.
fn set_and_down(
    img: &GrayImage,
    u16_scale: f32,
    l0: &mut ImageF32,
    l1: &mut ImageF32,
    tmp: &mut Vec<f32>,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { set_and_down_avx2(img, u16_scale, l0, l1, tmp) };
    }
    set_and_down_impl(img, u16_scale, l0, l1, tmp)
}

/// An image pyramid: level 0 is the input, level `l + 1` = [`pyr_down`] of level `l`.
#[derive(Clone, Debug, Default)]
pub struct Pyramid {
    /// Levels, finest first.
    pub levels: Vec<ImageF32>,
    tmp: Vec<f32>,
}

impl Pyramid {
    /// Rebuilds all levels `0..=max_level` from an 8/16-bit image, reusing the buffers.
    pub fn build(&mut self, img: &GrayImage, max_level: usize, u16_scale: f32) {
        self.levels.resize_with(max_level + 1, ImageF32::default);
        if max_level == 0 {
            self.levels[0].set_from(img, u16_scale);
            return;
        }
        let (l0, rest) = self.levels.split_at_mut(1);
        set_and_down(img, u16_scale, &mut l0[0], &mut rest[0], &mut self.tmp);
        for l in 2..self.levels.len() {
            let (lo, hi) = self.levels.split_at_mut(l);
            pyr_down(&lo[l - 1], &mut hi[0], &mut self.tmp);
        }
    }

    /// Rebuilds levels `1..` from level 0 (already set), reusing the buffers.
    pub fn build_upper(&mut self) {
        for l in 1..self.levels.len() {
            let (lo, hi) = self.levels.split_at_mut(l);
            pyr_down(&lo[l - 1], &mut hi[0], &mut self.tmp);
        }
    }

    /// A pyramid with `max_level + 1` levels over an f32 image.
    pub fn from_f32(level0: ImageF32, max_level: usize) -> Self {
        let mut p = Pyramid {
            levels: vec![ImageF32::default(); max_level + 1],
            tmp: Vec::new(),
        };
        p.levels[0] = level0;
        p.build_upper();
        p
    }

    /// The finest level.
    pub fn base(&self) -> &ImageF32 {
        &self.levels[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fused level-0/level-1 sweep and the per-row filter equal the plain definition
    /// (convert, then blur and subsample) bit for bit, on odd, even and tiny sizes.
    #[test]
    fn fused_build_equals_set_from_then_pyr_down() {
        for (w, h) in [
            (37usize, 23usize),
            (40, 30),
            (3, 3),
            (4, 17),
            (2, 9),
            (1, 1),
        ] {
            let px: Vec<u8> = (0..w * h).map(|i| ((i * 7919) % 251) as u8).collect();
            let img = GrayImage::from_u8(w as u32, h as u32, px);
            let mut p = Pyramid::default();
            p.build(&img, 3, 1.0);
            let mut l0 = ImageF32::default();
            l0.set_from(&img, 1.0);
            let mut want = vec![l0];
            let mut tmp = Vec::new();
            for l in 1..=3 {
                let mut next = ImageF32::default();
                reference_down(&want[l - 1], &mut next);
                want.push(next);
            }
            for (a, b) in p.levels.iter().zip(&want) {
                assert_eq!((a.width, a.height), (b.width, b.height));
                assert!(
                    a.data
                        .iter()
                        .zip(&b.data)
                        .all(|(x, y)| x.to_bits() == y.to_bits())
                );
            }
            let mut again = ImageF32::default();
            pyr_down(&want[0], &mut again, &mut tmp);
            assert_eq!(again, want[1]);
        }
    }

    /// The definition: [1 4 6 4 1]/16 vertically then horizontally (reflect-101), 2× subsampled.
    fn reference_down(src: &ImageF32, dst: &mut ImageF32) {
        let (w, h) = (src.width, src.height);
        let (w2, h2) = (half_size(w), half_size(h));
        dst.resize(w2, h2);
        const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
        for y in 0..h2 {
            for x in 0..w2 {
                dst.data[y * w2 + x] = if w < 3 || h < 3 {
                    src.at((2 * x).min(w - 1), (2 * y).min(h - 1))
                } else {
                    let v = |c: usize| {
                        let r = |d: isize| src.at(c, reflect(2 * y as isize + d, h));
                        K[0] * (r(-2) + r(2)) + K[1] * (r(-1) + r(1)) + K[2] * r(0)
                    };
                    let c = |d: isize| v(reflect(2 * x as isize + d, w));
                    if x >= 1 && 2 * x + 2 < w {
                        K[0] * (c(-2) + c(2)) + K[1] * (c(-1) + c(1)) + K[2] * c(0)
                    } else {
                        let mut s = 0.0;
                        for (k, kv) in K.iter().enumerate() {
                            s += kv * c(k as isize - 2);
                        }
                        s
                    }
                };
            }
        }
    }
}
