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
        match &img.pixels {
            Pixels::U8(p) => {
                for (d, &s) in self.data.iter_mut().zip(p) {
                    *d = s as f32;
                }
            }
            Pixels::U16(p) => {
                for (d, &s) in self.data.iter_mut().zip(p) {
                    *d = s as f32 * u16_scale;
                }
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
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    // Vertical pass on full rows (vectorizes): tmp is w × h2.
    tmp.resize(w * h2, 0.0);
    for y in 0..h2 {
        let cy = 2 * y as isize;
        let rows = [
            reflect(cy - 2, h),
            reflect(cy - 1, h),
            reflect(cy, h),
            reflect(cy + 1, h),
            reflect(cy + 2, h),
        ];
        let r0 = &src.data[rows[0] * w..rows[0] * w + w];
        let r1 = &src.data[rows[1] * w..rows[1] * w + w];
        let r2 = &src.data[rows[2] * w..rows[2] * w + w];
        let r3 = &src.data[rows[3] * w..rows[3] * w + w];
        let r4 = &src.data[rows[4] * w..rows[4] * w + w];
        let out = &mut tmp[y * w..y * w + w];
        for x in 0..w {
            out[x] = K[0] * (r0[x] + r4[x]) + K[1] * (r1[x] + r3[x]) + K[2] * r2[x];
        }
    }
    // Horizontal pass with 2× subsampling.
    for y in 0..h2 {
        let row = &tmp[y * w..y * w + w];
        let out = &mut dst.data[y * w2..y * w2 + w2];
        // Interior: 2x-2 ≥ 0 and 2x+2 ≤ w-1.
        let x_lo = 1usize.min(w2);
        let x_hi = if w >= 3 { ((w - 3) / 2).min(w2 - 1) } else { 0 };
        let edge = |x: usize| -> f32 {
            let c = 2 * x as isize;
            let mut s = 0.0;
            for (k, kv) in K.iter().enumerate() {
                s += kv * row[reflect(c + k as isize - 2, w)];
            }
            s
        };
        for (x, o) in out.iter_mut().enumerate().take(x_lo) {
            *o = edge(x);
        }
        if x_lo <= x_hi {
            for (x, o) in out.iter_mut().enumerate().take(x_hi + 1).skip(x_lo) {
                let c = 2 * x;
                let p = &row[c - 2..c + 3];
                *o = K[0] * (p[0] + p[4]) + K[1] * (p[1] + p[3]) + K[2] * p[2];
            }
        }
        for (x, o) in out.iter_mut().enumerate().skip((x_hi + 1).max(x_lo)) {
            *o = edge(x);
        }
    }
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
        self.levels[0].set_from(img, u16_scale);
        self.build_upper();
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
