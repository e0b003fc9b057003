//! The simulated 3-D world: an enclosing room (seen from inside) or a ground plane, plus
//! yawed boxes (pillars, furniture, buildings, parked cars), each face with its own procedural
//! [`Material`]. Ray casting is f32 and analytic (slab tests); scenes are built around a
//! trajectory so that nothing intersects the path.

use crate::terrain::Terrain;
use crate::texture::{Material, Pattern};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// f32 3-vector used by the renderer.
pub type V3 = Vector3<f32>;

/// An axis-aligned room seen from inside; faces −x, +x, −y, +y, floor (−z), ceiling (+z).
#[derive(Clone, Debug)]
pub struct Room {
    /// Lower corner, metres.
    pub min: V3,
    /// Upper corner, metres.
    pub max: V3,
    /// Materials of the six faces.
    pub mats: [Material; 6],
}

/// The ground seen from above (roads): an infinite horizontal plane z = `z`, or a terrain that
/// follows a climbing path.
#[derive(Clone, Debug)]
pub struct Ground {
    /// Height of the plane, metres (ignored with a terrain).
    pub z: f32,
    /// Surface material.
    pub mat: Material,
    /// Height field replacing the plane, if any.
    pub terrain: Option<Terrain>,
}

/// A solid box rotated by `yaw` about the world z axis; faces −x, +x, −y, +y, −z, +z (local).
#[derive(Clone, Debug)]
pub struct SolidBox {
    /// Centre, metres.
    pub center: V3,
    /// Half extents along the local axes.
    pub half: V3,
    /// cos(yaw), sin(yaw).
    pub cs: (f32, f32),
    /// Materials of the six faces.
    pub mats: [Material; 6],
}

impl SolidBox {
    /// Radius of the bounding sphere.
    pub fn radius(&self) -> f32 {
        self.half.norm()
    }

    fn to_local(&self, v: &V3) -> V3 {
        let (c, s) = self.cs;
        V3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
    }

    fn to_world(&self, v: &V3) -> V3 {
        let (c, s) = self.cs;
        V3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
    }

    /// Entry distance along the ray and the local face index, if the ray enters before `t_max`.
    #[inline]
    fn intersect(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, usize)> {
        let lo = self.to_local(&(o - self.center));
        let ld = self.to_local(d);
        let mut t_near = f32::NEG_INFINITY;
        let mut t_far = t_max;
        let mut face = 0;
        for k in 0..3 {
            let inv = 1.0 / ld[k];
            let mut t0 = (-self.half[k] - lo[k]) * inv;
            let mut t1 = (self.half[k] - lo[k]) * inv;
            let mut f = 2 * k;
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
                f += 1;
            }
            if t0 > t_near {
                t_near = t0;
                face = f;
            }
            t_far = t_far.min(t1);
        }
        (t_near <= t_far && t_near > 1e-4).then_some((t_near, face))
    }

    /// Squared distance from a point to the box (0 inside).
    pub fn dist2(&self, p: &V3) -> f32 {
        let l = self.to_local(&(p - self.center));
        let mut s = 0.0;
        for k in 0..3 {
            let e = (l[k].abs() - self.half[k]).max(0.0);
            s += e * e;
        }
        s
    }
}

/// A ray hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit<'a> {
    /// Distance along the (unit) ray, metres.
    pub t: f32,
    /// Unit normal facing the ray origin.
    pub normal: V3,
    /// Surface coordinates, metres.
    pub u: f32,
    /// Surface coordinates, metres.
    pub v: f32,
    /// Material of the face.
    pub mat: &'a Material,
}

/// The world.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// Enclosing room, if any.
    pub room: Option<Room>,
    /// Ground plane, if any.
    pub ground: Option<Ground>,
    /// Solid boxes.
    pub boxes: Vec<SolidBox>,
    /// Albedo of rays that hit nothing.
    pub sky: f32,
}

/// Surface coordinates of a point on the face with normal along axis `axis` (local frame):
/// the two remaining coordinates, vertical last for side faces.
#[inline(always)]
fn face_uv(p: &V3, axis: usize) -> (f32, f32) {
    match axis {
        0 => (p.y, p.z),
        1 => (p.x, p.z),
        _ => (p.x, p.y),
    }
}

/// Fixed light direction for view-independent (Lambertian) face shading.
pub(crate) fn shade(n: &V3) -> f32 {
    const L: [f32; 3] = [0.32, 0.52, 0.79];
    0.62 + 0.38 * (n.x * L[0] + n.y * L[1] + n.z * L[2]).max(0.0)
}

impl Scene {
    /// Nearest hit among the room and the ground plane (not the terrain: [`Scene::terrain_hit`]):
    /// (distance, hit); distance is infinite without a hit.
    #[inline]
    fn background_hit(&self, o: &V3, d: &V3) -> (f32, Option<Hit<'_>>) {
        let mut best: Option<Hit<'_>> = None;
        let mut t_best = f32::INFINITY;
        if let Some(r) = &self.room {
            let mut face = 0;
            for k in 0..3 {
                let (t, f) = if d[k] > 0.0 {
                    ((r.max[k] - o[k]) / d[k], 2 * k + 1)
                } else {
                    ((r.min[k] - o[k]) / d[k], 2 * k)
                };
                if t > 0.0 && t < t_best {
                    t_best = t;
                    face = f;
                }
            }
            if t_best.is_finite() {
                let p = o + d * t_best;
                let axis = face / 2;
                let mut n = V3::zeros();
                n[axis] = if face % 2 == 1 { -1.0 } else { 1.0 };
                let (u, v) = face_uv(&p, axis);
                best = Some(Hit {
                    t: t_best,
                    normal: n,
                    u,
                    v,
                    mat: &r.mats[face],
                });
            }
        }
        // a terrain is tested last, up to the nearest other hit ([`Scene::terrain_hit`])
        if let Some(g) = &self.ground
            && g.terrain.is_none()
            && d.z < 0.0
        {
            let t = (g.z - o.z) / d.z;
            if t > 0.0 && t < t_best {
                t_best = t;
                let p = o + d * t;
                best = Some(Hit {
                    t,
                    normal: V3::z(),
                    u: p.x,
                    v: p.y,
                    mat: &g.mat,
                });
            }
        }
        (t_best, best)
    }

    /// The terrain's hit if nearer than `t_best`, else `best` (tested after the boxes: a ray
    /// that meets a building stops walking the height field there).
    #[inline]
    fn terrain_hit<'a>(
        &'a self,
        o: &V3,
        d: &V3,
        t_best: f32,
        best: Option<Hit<'a>>,
    ) -> Option<Hit<'a>> {
        if let Some(g) = &self.ground
            && let Some(tr) = &g.terrain
            && let Some((t, n)) = tr.intersect(o, d, t_best)
        {
            let p = o + d * t;
            return Some(Hit {
                t,
                normal: n,
                u: p.x,
                v: p.y,
                mat: &g.mat,
            });
        }
        best
    }

    /// Hit of box `i` if nearer than `t_best`.
    #[inline]
    fn box_hit(&self, i: usize, o: &V3, d: &V3, t_best: f32) -> Option<Hit<'_>> {
        let b = &self.boxes[i];
        let (t, face) = b.intersect(o, d, t_best)?;
        let axis = face / 2;
        let lp = b.to_local(&(o + d * t - b.center));
        let mut ln = V3::zeros();
        ln[axis] = if face % 2 == 1 { 1.0 } else { -1.0 };
        // Offset by the centre so that faces of different boxes differ.
        let (u, v) = face_uv(&(lp + b.center), axis);
        Some(Hit {
            t,
            normal: b.to_world(&ln),
            u,
            v,
            mat: &b.mats[face],
        })
    }

    /// Nearest hit of the unit ray o + t d, testing only the boxes in `cand` (sorted by their
    /// lower bound on the distance, so the search stops early).
    #[inline]
    pub fn raycast_among(&self, o: &V3, d: &V3, cand: &[(f32, u32)]) -> Option<Hit<'_>> {
        let (mut t_best, mut best) = self.background_hit(o, d);
        for &(near, i) in cand {
            if near >= t_best {
                break;
            }
            if let Some(h) = self.box_hit(i as usize, o, d, t_best) {
                t_best = h.t;
                best = Some(h);
            }
        }
        self.terrain_hit(o, d, t_best, best)
    }

    /// Nearest hit of the unit ray o + t d against the whole scene (no culling structure: for
    /// tests and landmark generation).
    pub fn raycast(&self, o: &V3, d: &V3) -> Option<Hit<'_>> {
        let (mut t_best, mut best) = self.background_hit(o, d);
        for i in 0..self.boxes.len() {
            if let Some(h) = self.box_hit(i, o, d, t_best) {
                t_best = h.t;
                best = Some(h);
            }
        }
        self.terrain_hit(o, d, t_best, best)
    }

    /// Whether the segment from `a` to `b` is free of surfaces (up to `tol` metres before `b`).
    pub fn visible(&self, a: &V3, b: &V3, tol: f32) -> bool {
        let d = b - a;
        let len = d.norm();
        if len < 1e-6 {
            return true;
        }
        let d = d / len;
        let t_max = len - tol;
        if self.background_hit(a, &d).0 < t_max {
            return false;
        }
        !self.boxes.iter().any(|bx| {
            (bx.center - a).norm() - bx.radius() < t_max && bx.intersect(a, &d, t_max).is_some()
        }) && self.terrain_hit(a, &d, t_max, None).is_none()
    }
}

fn material(rng: &mut ChaCha8Rng, base: (f32, f32), pattern: Pattern, scale: f32) -> Material {
    Material {
        base: rng.random_range(base.0..base.1),
        noise_amp: rng.random_range(0.12..0.22),
        noise_wavelength: scale * rng.random_range(0.8..1.6),
        blob_cell: scale * rng.random_range(0.5..0.9),
        blob_contrast: rng.random_range(0.2..0.4),
        pattern,
        seed: rng.random(),
    }
}

fn six(
    rng: &mut ChaCha8Rng,
    side: &dyn Fn(&mut ChaCha8Rng) -> Material,
    top: Material,
) -> [Material; 6] {
    [side(rng), side(rng), side(rng), side(rng), top, top]
}

/// Minimum squared distance from a box to any path point.
fn clearance2(b: &SolidBox, path: &[V3]) -> f32 {
    let r = b.radius();
    path.iter()
        .filter(|p| (*p - b.center).norm() < r + 10.0)
        .map(|p| b.dist2(p))
        .fold(f32::INFINITY, f32::min)
}

fn to_v3(p: &Vector3<f64>) -> V3 {
    V3::new(p.x as f32, p.y as f32, p.z as f32)
}

/// A room enclosing the path (sensor positions) with `margin` metres of free space around it,
/// furnished with pillars and boxes that keep at least 0.7 m from the path.
pub fn room_around(path: &[Vector3<f64>], margin: f64, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5ce0e);
    let pts: Vec<V3> = path.iter().map(to_v3).collect();
    let mut min = V3::repeat(f32::INFINITY);
    let mut max = V3::repeat(f32::NEG_INFINITY);
    for p in &pts {
        min = min.inf(p);
        max = max.sup(p);
    }
    if pts.is_empty() {
        min = V3::new(-1.0, -1.0, 1.0);
        max = V3::new(1.0, 1.0, 1.5);
    }
    let m = margin as f32;
    let min = V3::new(min.x - m, min.y - m, (min.z - 0.9).min(0.0));
    let max = V3::new(max.x + m, max.y + m, max.z + 1.0);
    let wall = |r: &mut ChaCha8Rng| material(r, (0.45, 0.7), Pattern::Plain, 1.0);
    let floor = material(&mut rng, (0.35, 0.5), Pattern::Tiles(0.6), 1.0);
    let ceiling = material(&mut rng, (0.6, 0.75), Pattern::Tiles(1.2), 1.5);
    let mats = [
        wall(&mut rng),
        wall(&mut rng),
        wall(&mut rng),
        wall(&mut rng),
        floor,
        ceiling,
    ];
    let room = Room { min, max, mats };
    let mut boxes = Vec::new();
    let mut attempts = 0;
    while boxes.len() < 14 && attempts < 400 {
        attempts += 1;
        let pillar = rng.random_bool(0.35);
        let (hw, hd, h) = if pillar {
            let w = rng.random_range(0.15..0.3);
            (w, w, max.z - min.z)
        } else {
            (
                rng.random_range(0.2..0.7),
                rng.random_range(0.2..0.6),
                rng.random_range(0.3..1.6),
            )
        };
        let x = rng.random_range(min.x + hw..max.x - hw);
        let y = rng.random_range(min.y + hw..max.y - hw);
        let yaw: f32 = rng.random_range(0.0..std::f32::consts::PI);
        let pat = if rng.random_bool(0.5) {
            Pattern::Stripes(rng.random_range(0.03..0.12))
        } else {
            Pattern::Plain
        };
        let side = |r: &mut ChaCha8Rng| material(r, (0.25, 0.8), pat, 0.4);
        let top = material(&mut rng, (0.3, 0.8), Pattern::Plain, 0.4);
        let b = SolidBox {
            center: V3::new(x, y, min.z + 0.5 * h),
            half: V3::new(hw, hd, 0.5 * h),
            cs: (yaw.cos(), yaw.sin()),
            mats: six(&mut rng, &side, top),
        };
        if clearance2(&b, &pts) > 0.7 * 0.7 {
            boxes.push(b);
        }
    }
    Scene {
        room: Some(room),
        ground: None,
        boxes,
        sky: 0.0,
    }
}

/// Height range of a path above which the street's ground follows it ([`Terrain`]) instead of
/// being one plane, metres.
const FLAT_RANGE_M: f32 = 0.5;

/// A street scene along a driven path (sensor positions `height` metres above the road): a
/// textured road, buildings with windowed facades on both sides, parked cars and poles; nothing
/// closer than 5 m (buildings) or 2.5 m (cars, poles) to the path. The road is a plane under
/// the path's lowest point when the path is flat to [`FLAT_RANGE_M`]; else a terrain under the
/// path (each object standing on the road under the path point it was placed from, and reaching
/// 4 m below it so that it stands on a slope without floating).
pub fn street_along(path: &[Vector3<f64>], height: f64, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x57ee7);
    let pts: Vec<V3> = path.iter().map(to_v3).collect();
    let (zlo, zhi) = pts
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| {
            (a.min(p.z), b.max(p.z))
        });
    let h = height as f32;
    let terrain = (zhi - zlo > FLAT_RANGE_M).then(|| {
        let ground: Vec<V3> = pts.iter().map(|p| V3::new(p.x, p.y, p.z - h)).collect();
        Terrain::along(&ground, 80.0, 4.0)
    });
    // the road under a path point, and how far below it objects reach
    let (road_z, skirt) = match &terrain {
        Some(_) => (None, 4.0f32),
        None => (Some(zlo - h), 0.0),
    };
    let ground_at = |p: &V3| road_z.unwrap_or(p.z - h);
    let road = Material {
        base: 0.32,
        noise_amp: 0.16,
        noise_wavelength: 3.0,
        blob_cell: 2.5,
        blob_contrast: 0.18,
        pattern: Pattern::Plain,
        seed: rng.random(),
    };
    let mut boxes = Vec::new();
    let try_add = |b: SolidBox, clear: f32, boxes: &mut Vec<SolidBox>| {
        if clearance2(&b, &pts) > clear * clear {
            boxes.push(b);
        }
    };
    // Walk the path by arc length.
    let mut s_next = 0.0f32;
    let mut s = 0.0f32;
    for w in pts.windows(2) {
        let seg = w[1] - w[0];
        let len = (seg.x * seg.x + seg.y * seg.y).sqrt();
        s += len;
        if s < s_next || len < 1e-6 {
            continue;
        }
        s_next = s + rng.random_range(5.0..9.0);
        let t = V3::new(seg.x / len, seg.y / len, 0.0);
        let n = V3::new(-t.y, t.x, 0.0);
        let gz = ground_at(&w[1]) - skirt;
        // an object of height 2·half standing on the road and reaching `skirt` below it
        let stand = |c: V3, mut half: V3| {
            half.z += 0.5 * skirt;
            (V3::new(c.x, c.y, gz + half.z), half)
        };
        let yaw = t.y.atan2(t.x);
        let cs = (yaw.cos(), yaw.sin());
        for side in [-1.0f32, 1.0] {
            // Building.
            let half = V3::new(
                rng.random_range(4.0..8.0),
                rng.random_range(4.0..7.0),
                0.5 * rng.random_range(6.0..22.0),
            );
            let off = rng.random_range(9.0..12.5) + half.y;
            let su = rng.random_range(2.0..3.2);
            let sv = rng.random_range(2.8..3.4);
            let facade =
                |r: &mut ChaCha8Rng| material(r, (0.4, 0.8), Pattern::Windows(su, sv), 3.0);
            let roof = material(&mut rng, (0.3, 0.6), Pattern::Plain, 3.0);
            let c = w[1] + n * (side * off);
            let (center, hz) = stand(c, half);
            try_add(
                SolidBox {
                    center,
                    half: hz,
                    cs,
                    mats: six(&mut rng, &facade, roof),
                },
                5.0,
                &mut boxes,
            );
            // Parked car.
            if rng.random_bool(0.45) {
                let half = V3::new(2.1, 0.9, 0.75);
                let c = w[1] + n * (side * rng.random_range(4.0..4.6));
                let body = |r: &mut ChaCha8Rng| material(r, (0.15, 0.85), Pattern::Plain, 0.8);
                let top = material(&mut rng, (0.15, 0.85), Pattern::Plain, 0.8);
                let (center, hz) = stand(c, half);
                try_add(
                    SolidBox {
                        center,
                        half: hz,
                        cs,
                        mats: six(&mut rng, &body, top),
                    },
                    2.5,
                    &mut boxes,
                );
            }
            // Pole.
            if rng.random_bool(0.2) {
                let half = V3::new(0.12, 0.12, 2.8);
                let c = w[1] + n * (side * rng.random_range(6.0..7.0));
                let m = |r: &mut ChaCha8Rng| material(r, (0.2, 0.7), Pattern::Stripes(0.2), 0.3);
                let top = material(&mut rng, (0.2, 0.7), Pattern::Plain, 0.3);
                let (center, hz) = stand(c, half);
                try_add(
                    SolidBox {
                        center,
                        half: hz,
                        cs,
                        mats: six(&mut rng, &m, top),
                    },
                    2.5,
                    &mut boxes,
                );
            }
        }
    }
    Scene {
        room: None,
        ground: Some(Ground {
            z: road_z.unwrap_or(zlo - h),
            mat: road,
            terrain,
        }),
        boxes,
        sky: 0.72,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn room_ray_hits_expected_wall_and_boxes_keep_clear() {
        let path: Vec<Vector3<f64>> = (0..100)
            .map(|k| Vector3::new((k as f64 * 0.1).sin(), (k as f64 * 0.07).cos(), 1.5))
            .collect();
        let s = room_around(&path, 1.5, 1);
        let r = s.room.as_ref().unwrap();
        assert!(!s.boxes.is_empty());
        // From a path point straight up: the ceiling (or a pillar top can't be above), at max.z.
        let o = V3::new(0.0, 1.0, 1.5);
        let h = s.raycast(&o, &V3::z()).unwrap();
        assert!((h.t - (r.max.z - 1.5)).abs() < 1e-4);
        assert_eq!(h.normal, -V3::z());
        for b in &s.boxes {
            for p in &path {
                assert!(b.dist2(&to_v3(p)) > 0.49);
            }
        }
    }

    #[test]
    fn a_climbing_street_stands_on_a_terrain_under_the_path() {
        // 300 m climbing 15 m with a bend; the sensor 1.65 m above the road
        let path: Vec<Vector3<f64>> = (0..300)
            .map(|k| {
                let s = k as f64;
                Vector3::new(s, 20.0 * (s / 150.0).sin(), 1.65 + 0.05 * s)
            })
            .collect();
        let s = street_along(&path, 1.65, 2);
        let g = s.ground.as_ref().unwrap();
        let tr = g.terrain.as_ref().expect("a climbing path gets a terrain");
        // straight down from every path point: the road, 1.65 m below
        for p in path.iter().step_by(5) {
            let o = to_v3(p);
            let h = s.raycast(&o, &-V3::z()).unwrap();
            assert!((h.t - 1.65).abs() < 0.05, "{p:?}: {}", h.t);
            assert!(std::ptr::eq(h.mat, &g.mat));
        }
        // every object reaches below the road at its centre (none floats on the slope)
        assert!(s.boxes.len() > 50);
        for b in &s.boxes {
            let z = tr.height(b.center.x, b.center.y).unwrap();
            assert!(b.center.z - b.half.z < z, "{:?} floats above {z}", b.center);
        }
        // a flat path keeps the plane
        let flat: Vec<Vector3<f64>> = path.iter().map(|p| Vector3::new(p.x, p.y, 1.65)).collect();
        let f = street_along(&flat, 1.65, 2);
        let g = f.ground.as_ref().unwrap();
        assert!(g.terrain.is_none() && g.z == 0.0);
    }

    #[test]
    fn box_intersection_matches_surface() {
        let b = SolidBox {
            center: V3::new(5.0, 0.0, 0.0),
            half: V3::new(1.0, 2.0, 3.0),
            cs: (0.6f32.cos(), 0.6f32.sin()),
            mats: [Material {
                base: 0.5,
                noise_amp: 0.0,
                noise_wavelength: 1.0,
                blob_cell: 1.0,
                blob_contrast: 0.0,
                pattern: Pattern::Plain,
                seed: 0,
            }; 6],
        };
        let s = Scene {
            boxes: vec![b.clone()],
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut hits = 0;
        for _ in 0..200 {
            let d = V3::new(
                1.0,
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            )
            .normalize();
            if let Some(h) = s.raycast(&V3::zeros(), &d) {
                hits += 1;
                let p = d * h.t;
                // The hit lies on the surface: distance 0 and just outside along the normal.
                assert!(b.dist2(&p) < 1e-8);
                assert!(b.dist2(&(p + h.normal * 1e-3)) > 0.0);
                assert!(h.normal.dot(&d) < 0.0);
            }
        }
        assert!(hits > 50);
    }
}
