//! Terrain under a driven path that climbs: heights on a regular grid, piecewise linear over
//! two triangles per cell, so that the road follows the trajectory's height (KITTI 02 climbs
//! 58 m; a flat plane at the lowest point leaves the car tens of metres above the street).
//! Ray casting walks the grid's blocks and then their cells (Amanatides–Woo), skipping any
//! block or cell whose highest node the ray stays above.

use crate::scene::V3;

/// Cells per block side of the skip structure.
const BLOCK: usize = 8;

/// A height field z = h(x, y) over `[x0, x0 + cell·(nx−1)] × [y0, y0 + cell·(ny−1)]`; no
/// surface outside it.
#[derive(Clone, Debug)]
pub struct Terrain {
    x0: f32,
    y0: f32,
    cell: f32,
    /// Nodes per row and per column.
    nx: usize,
    ny: usize,
    /// Node heights, row-major (`iy·nx + ix`).
    h: Vec<f32>,
    /// Highest node of each cell, `(nx−1)·(ny−1)`.
    cell_max: Vec<f32>,
    /// Highest node of each block of `BLOCK × BLOCK` cells.
    block_max: Vec<f32>,
    bx: usize,
    by: usize,
    /// Highest node overall.
    z_max: f32,
}

/// Visits the cells of a `cell`-sized grid with origin `(x0, y0)` and `nx × ny` cells met by
/// the ray `o + t d` for `t ∈ [t0, t1]` (the ray's start inside the grid's box), in order,
/// calling `f(ix, iy, t_in, t_out)`; stops when `f` returns `Some`.
fn walk<T>(
    o: &V3,
    d: &V3,
    (x0, y0, cell): (f32, f32, f32),
    n: [usize; 2],
    t0: f32,
    t1: f32,
    mut f: impl FnMut(usize, usize, f32, f32) -> Option<T>,
) -> Option<T> {
    let origin = [x0, y0];
    let mut idx = [0usize; 2];
    // per axis: t of the next cell boundary, and t per cell
    let mut t_next = [f32::INFINITY; 2];
    let mut t_step = [f32::INFINITY; 2];
    for k in 0..2 {
        let p = (o[k] + d[k] * t0 - origin[k]) / cell;
        idx[k] = (p.floor().max(0.0) as usize).min(n[k] - 1);
        if d[k] > 0.0 {
            t_next[k] = t0 + ((idx[k] + 1) as f32 - p) * cell / d[k];
            t_step[k] = cell / d[k];
        } else if d[k] < 0.0 {
            t_next[k] = t0 + (idx[k] as f32 - p) * cell / d[k];
            t_step[k] = -cell / d[k];
        }
    }
    let mut t = t0;
    loop {
        let t_out = t_next[0].min(t_next[1]).min(t1);
        if let Some(v) = f(idx[0], idx[1], t, t_out) {
            return Some(v);
        }
        if t_out >= t1 {
            return None;
        }
        t = t_out;
        // step along the axis whose boundary comes first; leaving the grid ends the walk
        let k = if t_next[0] <= t_next[1] { 0 } else { 1 };
        t_next[k] += t_step[k];
        if d[k] > 0.0 {
            idx[k] += 1;
            if idx[k] >= n[k] {
                return None;
            }
        } else {
            idx[k] = idx[k].checked_sub(1)?;
        }
    }
}

impl Terrain {
    /// The terrain under `path` (ground points: the road surface under each sensor position):
    /// each node takes the height of the nearest ground point (horizontally), over the path's
    /// box grown by `margin` metres, with `cell`-metre cells.
    pub fn along(ground: &[V3], margin: f32, cell: f32) -> Terrain {
        // ground points at least 1 m apart suffice for the nearest-point heights
        let mut pts: Vec<V3> = Vec::new();
        for p in ground {
            if pts
                .last()
                .is_none_or(|q| (p.xy() - q.xy()).norm_squared() >= 1.0)
            {
                pts.push(*p);
            }
        }
        let (mut lo, mut hi) = (V3::repeat(f32::INFINITY), V3::repeat(f32::NEG_INFINITY));
        for p in &pts {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let x0 = lo.x - margin;
        let y0 = lo.y - margin;
        let nx = ((hi.x - lo.x + 2.0 * margin) / cell).ceil() as usize + 1;
        let ny = ((hi.y - lo.y + 2.0 * margin) / cell).ceil() as usize + 1;
        let mut h = vec![0.0f32; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let q = nalgebra::Vector2::new(x0 + ix as f32 * cell, y0 + iy as f32 * cell);
                let mut best = (f32::INFINITY, 0.0);
                for p in &pts {
                    let e = (p.xy() - q).norm_squared();
                    if e < best.0 {
                        best = (e, p.z);
                    }
                }
                h[iy * nx + ix] = best.1;
            }
        }
        let (cx, cy) = (nx - 1, ny - 1);
        let mut cell_max = vec![f32::NEG_INFINITY; cx * cy];
        for iy in 0..cy {
            for ix in 0..cx {
                let i = iy * nx + ix;
                cell_max[iy * cx + ix] = h[i].max(h[i + 1]).max(h[i + nx]).max(h[i + nx + 1]);
            }
        }
        let (bx, by) = (cx.div_ceil(BLOCK), cy.div_ceil(BLOCK));
        let mut block_max = vec![f32::NEG_INFINITY; bx * by];
        for iy in 0..cy {
            for ix in 0..cx {
                let b = &mut block_max[(iy / BLOCK) * bx + ix / BLOCK];
                *b = b.max(cell_max[iy * cx + ix]);
            }
        }
        let z_max = h.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        Terrain {
            x0,
            y0,
            cell,
            nx,
            ny,
            h,
            cell_max,
            block_max,
            bx,
            by,
            z_max,
        }
    }

    /// Height at `(x, y)` (`None` outside the grid).
    pub fn height(&self, x: f32, y: f32) -> Option<f32> {
        let fx = (x - self.x0) / self.cell;
        let fy = (y - self.y0) / self.cell;
        if !(fx >= 0.0 && fy >= 0.0 && fx <= (self.nx - 1) as f32 && fy <= (self.ny - 1) as f32) {
            return None;
        }
        let ix = (fx as usize).min(self.nx - 2);
        let iy = (fy as usize).min(self.ny - 2);
        let (n, _) = self.plane(ix, iy, fx - ix as f32, fy - iy as f32);
        Some(n)
    }

    /// Height and the plane `(z = a + b·x + c·y)` of the triangle of cell `(ix, iy)` holding the
    /// cell coordinates `(u, v)`: the lower triangle (u + v ≤ 1) or the upper one.
    #[inline]
    fn plane(&self, ix: usize, iy: usize, u: f32, v: f32) -> (f32, (f32, f32, f32)) {
        let i = iy * self.nx + ix;
        let (h00, h10, h01, h11) = (
            self.h[i],
            self.h[i + 1],
            self.h[i + self.nx],
            self.h[i + self.nx + 1],
        );
        // slopes per cell unit, then per metre
        let (su, sv, base) = if u + v <= 1.0 {
            (h10 - h00, h01 - h00, h00)
        } else {
            (h11 - h01, h11 - h10, h10 + h01 - h11)
        };
        let z = base + su * u + sv * v;
        let (b, c) = (su / self.cell, sv / self.cell);
        let xc = self.x0 + ix as f32 * self.cell;
        let yc = self.y0 + iy as f32 * self.cell;
        (z, (base - b * xc - c * yc, b, c))
    }

    /// First hit of the unit ray `o + t d` with `t ∈ (0, t_max)`: distance and upward unit
    /// normal.
    pub fn intersect(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, V3)> {
        // the ray's part inside the grid's box (xy slabs)
        let (mut t0, mut t1) = (0.0f32, t_max);
        let lo = [self.x0, self.y0];
        let hi = [
            self.x0 + (self.nx - 1) as f32 * self.cell,
            self.y0 + (self.ny - 1) as f32 * self.cell,
        ];
        for k in 0..2 {
            if d[k] == 0.0 {
                if o[k] < lo[k] || o[k] > hi[k] {
                    return None;
                }
            } else {
                let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        // above every node and rising: no hit
        if d.z >= 0.0 {
            if o.z + d.z * t0 > self.z_max {
                return None;
            }
            if d.z > 0.0 {
                t1 = t1.min((self.z_max - o.z) / d.z);
            }
        }
        if t0 >= t1 {
            return None;
        }
        let z_low = |a: f32, b: f32| o.z + d.z * if d.z > 0.0 { a } else { b };
        let (cx, cy) = (self.nx - 1, self.ny - 1);
        let bcell = self.cell * BLOCK as f32;
        walk(
            o,
            d,
            (self.x0, self.y0, bcell),
            [self.bx, self.by],
            t0,
            t1,
            |bi, bj, ta, tb| {
                if z_low(ta, tb) > self.block_max[bj * self.bx + bi] {
                    return None;
                }
                walk(
                    o,
                    d,
                    (self.x0, self.y0, self.cell),
                    [cx, cy],
                    ta,
                    tb,
                    |ix, iy, tc, td| {
                        if z_low(tc, td) > self.cell_max[iy * cx + ix] {
                            return None;
                        }
                        self.cell_hit(o, d, ix, iy, tc, td)
                    },
                )
            },
        )
    }

    /// Hit of the ray with the two triangles of cell `(ix, iy)` within `[ta, tb]`.
    #[inline]
    fn cell_hit(
        &self,
        o: &V3,
        d: &V3,
        ix: usize,
        iy: usize,
        ta: f32,
        tb: f32,
    ) -> Option<(f32, V3)> {
        let mut best: Option<(f32, V3)> = None;
        for upper in [false, true] {
            let (_, (a, b, c)) = self.plane(
                ix,
                iy,
                if upper { 1.0 } else { 0.0 },
                if upper { 1.0 } else { 0.0 },
            );
            // o.z + t d.z = a + b (o.x + t d.x) + c (o.y + t d.y)
            let den = d.z - b * d.x - c * d.y;
            if den >= 0.0 {
                continue; // seen from below or parallel
            }
            let t = (a + b * o.x + c * o.y - o.z) / den;
            if !(t >= ta - 1e-4 && t <= tb + 1e-4 && t > 0.0) || best.is_some_and(|(tt, _)| tt <= t)
            {
                continue;
            }
            let u = (o.x + d.x * t - self.x0) / self.cell - ix as f32;
            let v = (o.y + d.y * t - self.y0) / self.cell - iy as f32;
            if (u + v <= 1.0) != upper {
                best = Some((t, V3::new(-b, -c, 1.0).normalize()));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A road that climbs 20 m over 200 m, then turns and descends.
    fn hill() -> Vec<V3> {
        (0..400)
            .map(|k| {
                let s = k as f32;
                if s < 200.0 {
                    V3::new(s, 0.0, 0.1 * s)
                } else {
                    V3::new(200.0, s - 200.0, 20.0 - 0.05 * (s - 200.0))
                }
            })
            .collect()
    }

    #[test]
    fn terrain_follows_the_path_and_rays_hit_its_surface() {
        let g = hill();
        let t = Terrain::along(&g, 40.0, 2.0);
        // under the path, the height is the path's (to the interpolation between 1 m samples)
        for p in g.iter().step_by(7) {
            let z = t.height(p.x, p.y).unwrap();
            assert!((z - p.z).abs() < 0.15, "{p:?}: {z}");
        }
        assert!(t.height(-100.0, 0.0).is_none());
        // rays from 1.65 m above the road: every hit lies on the surface, its normal faces up,
        // and a brute-force march finds no earlier crossing
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hits = 0;
        for k in 0..400 {
            let p = g[(k * 37) % g.len()];
            let o = V3::new(p.x, p.y, p.z + 1.65);
            let d = V3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.4..0.15),
            )
            .normalize();
            let march = (1..20_000).map(|i| i as f32 * 0.01).find(|&s| {
                let q = o + d * s;
                t.height(q.x, q.y).is_some_and(|z| q.z < z)
            });
            match t.intersect(&o, &d, 1e4) {
                Some((s, n)) => {
                    hits += 1;
                    let q = o + d * s;
                    let z = t.height(q.x, q.y).unwrap();
                    assert!(
                        (q.z - z).abs() < 2e-3,
                        "hit off the surface: {} vs {z}",
                        q.z
                    );
                    assert!(n.z > 0.0 && n.dot(&d) < 0.0 && (n.norm() - 1.0).abs() < 1e-5);
                    let m = march.expect("the march crosses where the ray hits");
                    assert!((m - s).abs() < 0.02 + 1e-3 * s, "march {m} vs {s}");
                }
                None => assert!(march.is_none(), "missed a crossing at {march:?}"),
            }
        }
        assert!(hits > 200, "{hits}");
    }
}
