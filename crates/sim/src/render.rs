//! Per-pixel ray casting of a [`Scene`] through a real camera model.
//!
//! Once per camera a [`CameraLut`] stores each pixel's unit bearing (from `unproject`, so the
//! distortion is exact), its angular size (for the texture's anti-aliasing footprint) and a
//! bounding cone per 16×16 tile. Per frame, boxes are culled against each tile's cone and
//! sorted by distance, so a pixel tests only the few boxes its tile can see, nearest first,
//! with an early out. Intensity = exposure · face shading · albedo (view independent, so the
//! two cameras of a stereo pair see the same radiance), plus optional Gaussian sensor noise from a
//! per-pixel hash (deterministic, independent of the thread schedule).

use crate::scene::{Scene, V3, shade};
use crate::texture::{Material, hash3};
use camera::Camera;
use geometry::SE3;
use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;

const TILE: usize = 16;

/// Per-camera lookup tables.
#[derive(Clone, Debug)]
pub struct CameraLut {
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Unit bearing per pixel in the camera frame (zero where the model has no ray).
    bearings: Vec<V3>,
    /// Angle subtended by the pixel, rad.
    pix_angle: Vec<f32>,
    /// Per tile: axis (camera frame) and half-angle (rad) of a cone containing its rays.
    tiles: Vec<(V3, f32)>,
    tiles_x: usize,
}

impl CameraLut {
    /// Builds the tables by unprojecting every pixel centre (integer pixel coordinates, rows in
    /// parallel); a pixel's angular size is the larger of the angles between its horizontal and
    /// its vertical neighbours' rays, halved (one-sided at the borders).
    pub fn new(camera: &Camera<f64>, width: usize, height: usize) -> Self {
        let rows: Vec<Vec<Option<Vector3<f64>>>> = (0..height)
            .into_par_iter()
            .map(|y| {
                (0..width)
                    .map(|x| camera.unproject(&Vector2::new(x as f64, y as f64)))
                    .collect()
            })
            .collect();
        let at = |x: usize, y: usize| rows[y][x];
        // Angle per pixel step between the rays of two pixels `steps` apart.
        let ang = |p: Option<Vector3<f64>>, q: Option<Vector3<f64>>, steps: f64| match (p, q) {
            (Some(p), Some(q)) => p.angle(&q) / steps,
            _ => 0.0,
        };
        let mut bearings = Vec::with_capacity(width * height);
        let mut pix_angle = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                match at(x, y) {
                    Some(b) => {
                        let (x0, x1) = (x.saturating_sub(1), (x + 1).min(width - 1));
                        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(height - 1));
                        let ax = ang(at(x0, y), at(x1, y), (x1 - x0).max(1) as f64);
                        let ay = ang(at(x, y0), at(x, y1), (y1 - y0).max(1) as f64);
                        bearings.push(V3::new(b.x as f32, b.y as f32, b.z as f32));
                        pix_angle.push(ax.max(ay).max(1e-6) as f32);
                    }
                    None => {
                        bearings.push(V3::zeros());
                        pix_angle.push(0.0);
                    }
                }
            }
        }
        let tiles_x = width.div_ceil(TILE);
        let tiles_y = height.div_ceil(TILE);
        let mut tiles = Vec::with_capacity(tiles_x * tiles_y);
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let (x0, y0) = (tx * TILE, ty * TILE);
                let (x1, y1) = ((x0 + TILE).min(width), (y0 + TILE).min(height));
                let mut axis = V3::zeros();
                let mut max_pa = 0.0f32;
                for y in y0..y1 {
                    for x in x0..x1 {
                        axis += bearings[y * width + x];
                        max_pa = max_pa.max(pix_angle[y * width + x]);
                    }
                }
                if axis.norm() < 1e-9 {
                    tiles.push((V3::z(), std::f32::consts::PI));
                    continue;
                }
                axis.normalize_mut();
                let mut cos_min = 1.0f32;
                for y in y0..y1 {
                    for x in x0..x1 {
                        let b = bearings[y * width + x];
                        if b != V3::zeros() {
                            cos_min = cos_min.min(axis.dot(&b));
                        }
                    }
                }
                // Widen by a pixel so that rays between pixel centres stay inside.
                let half = cos_min.clamp(-1.0, 1.0).acos() + max_pa;
                tiles.push((axis, half.min(std::f32::consts::PI)));
            }
        }
        Self {
            width,
            height,
            bearings,
            pix_angle,
            tiles,
            tiles_x,
        }
    }

    /// Unit bearing of pixel (x, y), `None` outside the model's domain.
    pub fn bearing(&self, x: usize, y: usize) -> Option<V3> {
        let b = self.bearings[y * self.width + x];
        (b != V3::zeros()).then_some(b)
    }
}

/// Rendering options of one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shot {
    /// Global gain (exposure), 1 = nominal.
    pub exposure: f32,
    /// Gaussian sensor noise std, grey levels (0 = none).
    pub noise_std: f32,
    /// Seed of this image's sensor noise.
    pub noise_seed: u32,
}

/// Per-frame culling: for each tile the boxes whose bounding sphere meets its cone, sorted by
/// the lower bound of their distance.
struct Culled {
    offsets: Vec<u32>,
    items: Vec<(f32, u32)>,
}

fn cull(scene: &Scene, lut: &CameraLut, r_w_c: &Matrix3<f32>, o: &V3) -> Culled {
    // Bounding spheres relative to the camera, in the camera frame.
    let spheres: Vec<(V3, f32, f32, u32)> = scene
        .boxes
        .iter()
        .enumerate()
        .filter_map(|(i, b)| {
            let c = r_w_c.transpose() * (b.center - o);
            let dist = c.norm();
            let r = b.radius();
            (dist < 400.0 + r).then_some((c, r, dist, i as u32))
        })
        .collect();
    let mut offsets = Vec::with_capacity(lut.tiles.len() + 1);
    let mut items = Vec::new();
    offsets.push(0);
    for &(axis, half) in &lut.tiles {
        let start = items.len();
        for &(c, r, dist, i) in &spheres {
            // The sphere meets the cone iff angle(axis, c) ≤ half + asin(r / dist).
            let keep = dist <= r || {
                let reach = half + (r / dist).asin();
                reach >= std::f32::consts::PI || axis.dot(&c) >= dist * reach.cos()
            };
            if keep {
                items.push(((dist - r).max(0.0), i));
            }
        }
        items[start..].sort_by(|a, b| a.0.total_cmp(&b.0));
        offsets.push(items.len() as u32);
    }
    Culled { offsets, items }
}

/// Approximately standard normal from two 32-bit hashes (Irwin–Hall sum of four 16-bit
/// uniforms), cheap and deterministic.
#[inline(always)]
fn gauss(h1: u32, h2: u32) -> f32 {
    let s = (h1 & 0xffff) + (h1 >> 16) + (h2 & 0xffff) + (h2 >> 16);
    // Mean 2·65535, variance 4·65536²/12.
    (s as f32 - 131_070.0) * (1.732_050_8 / 65_536.0)
}

/// Per-row buffers of [`trace`].
#[derive(Default)]
struct Row<'a> {
    /// Hit distance, ∞ for sky / no ray.
    t: Vec<f32>,
    /// Radiance (shading × albedo) in [0, 1].
    rad: Vec<f32>,
    /// Surface coordinates and footprint of the hits (albedo inputs), shading factor.
    u: Vec<f32>,
    v: Vec<f32>,
    fp: Vec<f32>,
    shade: Vec<f32>,
    albedo: Vec<f32>,
    /// Material of each pixel's hit.
    mat: Vec<Option<&'a Material>>,
}

/// Casts every pixel of one camera at pose `t_w_c`, row by row, calling `f(y, t, radiance)`
/// with the row's hit distances (∞ for sky / no ray) and, if `radiance` is set, its
/// radiance (shading × albedo in [0, 1]). Ray casting is per pixel; the texture is evaluated
/// per run of pixels on the same surface, lane-parallel ([`Material::albedo_batch`]).
fn trace<F: FnMut(usize, &[f32], &[f32])>(
    scene: &Scene,
    lut: &CameraLut,
    t_w_c: &SE3<f64>,
    radiance: bool,
    mut f: F,
) {
    let r: Matrix3<f32> = t_w_c.r.matrix().cast();
    let o: V3 = t_w_c.t.cast();
    let culled = cull(scene, lut, &r, &o);
    let w = lut.width;
    let mut row = Row {
        t: vec![f32::INFINITY; w],
        rad: vec![0.0; w],
        u: vec![0.0; w],
        v: vec![0.0; w],
        fp: vec![0.0; w],
        shade: vec![0.0; w],
        albedo: vec![0.0; w],
        mat: vec![None; w],
    };
    for y in 0..lut.height {
        let ty = y / TILE;
        for x in 0..w {
            let i = y * w + x;
            let b = lut.bearings[i];
            row.mat[x] = None;
            if b == V3::zeros() {
                row.t[x] = f32::INFINITY;
                row.rad[x] = 0.0;
                continue;
            }
            let tile = ty * lut.tiles_x + x / TILE;
            let cand =
                &culled.items[culled.offsets[tile] as usize..culled.offsets[tile + 1] as usize];
            let d = r * b;
            match scene.raycast_among(&o, &d, cand) {
                Some(h) => {
                    row.t[x] = h.t;
                    let cos_i = h.normal.dot(&d).abs().max(0.2);
                    row.fp[x] = h.t * lut.pix_angle[i] / cos_i;
                    row.u[x] = h.u;
                    row.v[x] = h.v;
                    row.shade[x] = shade(&h.normal);
                    row.mat[x] = Some(h.mat);
                }
                None => {
                    row.t[x] = f32::INFINITY;
                    row.rad[x] = scene.sky;
                }
            }
        }
        if radiance {
            // Runs of pixels on the same material.
            let mut x = 0;
            while x < w {
                let Some(m) = row.mat[x] else {
                    x += 1;
                    continue;
                };
                let mut e = x + 1;
                while e < w && row.mat[e].is_some_and(|n| std::ptr::eq(n, m)) {
                    e += 1;
                }
                m.albedo_batch(
                    &row.u[x..e],
                    &row.v[x..e],
                    &row.fp[x..e],
                    &mut row.albedo[x..e],
                );
                for k in x..e {
                    row.rad[k] = row.albedo[k] * row.shade[k];
                }
                x = e;
            }
        }
        f(y, &row.t, &row.rad);
    }
}

/// Renders an 8-bit grayscale image (row-major, `width·height`) of the scene seen by a camera
/// at pose `t_w_c`.
pub fn render(scene: &Scene, lut: &CameraLut, t_w_c: &SE3<f64>, shot: &Shot, out: &mut [u8]) {
    let w = lut.width;
    let gain = 255.0 * 1.25 * shot.exposure;
    trace(scene, lut, t_w_c, true, |y, _, rad| {
        let o = &mut out[y * w..(y + 1) * w];
        expose(rad, gain, shot, y * w, o);
    });
}

/// Grey levels of one row (first pixel index `i0`): radiance × gain plus the sensor noise,
/// rounded and clamped; lane-parallel (AVX2 when available, same values either way).
fn expose(rad: &[f32], gain: f32, shot: &Shot, i0: usize, out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        fn avx2(rad: &[f32], gain: f32, shot: &Shot, i0: usize, out: &mut [u8]) {
            expose_impl(rad, gain, shot, i0, out);
        }
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { avx2(rad, gain, shot, i0, out) };
        return;
    }
    expose_impl(rad, gain, shot, i0, out);
}

#[inline(always)]
fn expose_impl(rad: &[f32], gain: f32, shot: &Shot, i0: usize, out: &mut [u8]) {
    let rad = &rad[..out.len()];
    if shot.noise_std > 0.0 {
        for (x, (o, &r)) in out.iter_mut().zip(rad).enumerate() {
            let i = (i0 + x) as i32;
            let h1 = hash3(i, 0x51, shot.noise_seed);
            let h2 = hash3(i, 0xa7, shot.noise_seed);
            let v = r * gain + shot.noise_std * gauss(h1, h2);
            // Round half up without a libm call (v ≥ 0 after the clamp).
            *o = (v.clamp(0.0, 255.0) + 0.5) as u8;
        }
    } else {
        for (o, &r) in out.iter_mut().zip(rad) {
            *o = ((r * gain).clamp(0.0, 255.0) + 0.5) as u8;
        }
    }
}

/// Hit distance (metres along the ray, ∞ where nothing is hit) for every pixel.
pub fn render_depth(scene: &Scene, lut: &CameraLut, t_w_c: &SE3<f64>) -> Vec<f32> {
    let w = lut.width;
    let mut d = vec![f32::INFINITY; w * lut.height];
    trace(scene, lut, t_w_c, false, |y, t, _| {
        d[y * w..(y + 1) * w].copy_from_slice(t)
    });
    d
}

/// Encodes an 8-bit grayscale PNG (fast deflate, the "Sub" filter on every row).
///
/// The row filter decides how fast a reader decodes the file. The encoder's default
/// (adaptive: Paeth on nine rows in ten here) made the rendered images decode 1.7× slower
/// than the real EuRoC images (1.76 against 1.06 ms in one run on this machine, the real ones
/// from `../shared/data/euroc_V1_01_easy_micro`), so real-time factors on rendered sequences
/// understated those on real data. "Sub" decodes as fast as the real files (1.02–1.07 ms)
/// for a file 5 % larger; "Up" would decode faster than real data (0.61 ms).
pub fn encode_png(
    width: usize,
    height: usize,
    pixels: &[u8],
) -> Result<Vec<u8>, png::EncodingError> {
    let mut buf = Vec::with_capacity(pixels.len() / 2);
    {
        let mut enc = png::Encoder::new(&mut buf, width as u32, height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        enc.set_filter(png::Filter::Sub);
        let mut w = enc.write_header()?;
        w.write_image_data(pixels)?;
        w.finish()?;
    }
    Ok(buf)
}
