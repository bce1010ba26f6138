//! The back's relief (spec §4.3.1): its height over a level's nominal ceiling plane on a
//! square grid, and where a camera sees a point of the back on that plane. Every step that maps a
//! pixel onto the ceiling (the mosaic's projection, the refinement) looks heights up
//! here; [`crate::register::relief`] estimates them from the overlap of frames.

/// Height of the back above a level's nominal plane (metres, positive away from the
/// camera) on a grid of square cells aligned with the mosaic's: cell `(c, q)` of the
/// level's global grid has its centre at world `((c + 0.5) s, -(q + 0.5) s)` for cell
/// size `s`. NaN where it was not estimated; heights between cell centres are
/// bilinear.
#[derive(Clone, Debug, PartialEq)]
pub struct Relief {
    pub cell_m: f64,
    /// Global cell column and row of the grid's first cell.
    pub c0: i64,
    pub q0: i64,
    pub width: usize,
    pub height: usize,
    /// Row by row, `width * height`.
    pub heights_m: Vec<f32>,
}

impl Relief {
    /// A grid of cells of `cell_m` covering the world box `[x_min, y_min, x_max,
    /// y_max]`, every height not estimated; `None` for a box that is empty, not finite
    /// or over `max_cells` cells.
    pub fn covering(cell_m: f64, bbox: [f64; 4], max_cells: usize) -> Option<Relief> {
        let [x0, y0, x1, y1] = bbox;
        if !(cell_m > 0.0 && [x0, y0, x1, y1].iter().all(|v| v.is_finite())) || x1 < x0 || y1 < y0 {
            return None;
        }
        let c0 = (x0 / cell_m).floor() as i64;
        let c1 = (x1 / cell_m).ceil() as i64;
        let q0 = (-y1 / cell_m).floor() as i64;
        let q1 = (-y0 / cell_m).ceil() as i64;
        let (width, height) = ((c1 - c0).max(1) as usize, (q1 - q0).max(1) as usize);
        if width.checked_mul(height)? > max_cells {
            return None;
        }
        Some(Relief {
            cell_m,
            c0,
            q0,
            width,
            height,
            heights_m: vec![f32::NAN; width * height],
        })
    }

    /// World position of the centre of grid cell `(i, j)` (local indices).
    pub fn cell_centre(&self, i: usize, j: usize) -> [f64; 2] {
        [
            (self.c0 + i as i64) as f64 * self.cell_m + 0.5 * self.cell_m,
            -((self.q0 + j as i64) as f64 * self.cell_m + 0.5 * self.cell_m),
        ]
    }

    /// The local cell whose centre is nearest `p`, if inside the grid.
    pub fn cell_at(&self, p: [f64; 2]) -> Option<(usize, usize)> {
        let i = (p[0] / self.cell_m).floor() as i64 - self.c0;
        let j = (-p[1] / self.cell_m).floor() as i64 - self.q0;
        (i >= 0 && j >= 0 && (i as usize) < self.width && (j as usize) < self.height)
            .then_some((i as usize, j as usize))
    }

    /// Cell `(i, j)`'s height (local indices), the plane (0) where it is off the grid or
    /// not estimated.
    fn node_height(&self, i: i64, j: i64) -> f64 {
        if i < 0 || j < 0 || i as usize >= self.width || j as usize >= self.height {
            return 0.0;
        }
        let v = self.heights_m[j as usize * self.width + i as usize];
        if v.is_finite() { v as f64 } else { 0.0 }
    }

    /// The height at world `p`, bilinear between the cell centres around it; cells not
    /// estimated, and everything off the grid, count as the plane (0).
    pub fn height_at(&self, p: [f64; 2]) -> f64 {
        let gx = p[0] / self.cell_m - 0.5 - self.c0 as f64;
        let gy = -p[1] / self.cell_m - 0.5 - self.q0 as f64;
        let (fx, fy) = (gx.floor(), gy.floor());
        let (ix, iy) = (fx as i64, fy as i64);
        let (tx, ty) = (gx - fx, gy - fy);
        let at = |i: i64, j: i64| self.node_height(i, j);
        let top = at(ix, iy) * (1.0 - tx) + at(ix + 1, iy) * tx;
        let bottom = at(ix, iy + 1) * (1.0 - tx) + at(ix + 1, iy + 1) * tx;
        top * (1.0 - ty) + bottom * ty
    }

    /// [`Relief::height_at`] at `(x0 + k dx, y)` for every `k` of `out`: one row of a
    /// grid, its two rows of cells looked up once.
    pub fn row_heights(&self, x0: f64, dx: f64, y: f64, out: &mut [f64]) {
        let gy = -y / self.cell_m - 0.5 - self.q0 as f64;
        let fy = gy.floor();
        let (iy, ty) = (fy as i64, gy - fy);
        let at = |i: i64, j: i64| self.node_height(i, j);
        let step = dx / self.cell_m;
        let g0 = x0 / self.cell_m - 0.5 - self.c0 as f64;
        let Some(last) = out.len().checked_sub(1) else {
            return;
        };
        // The columns of cells the row crosses, each blended between its two rows once;
        // a point then reads the two around it (no branch a point).
        let (first_ix, last_ix) = (g0.floor() as i64, (g0 + last as f64 * step).floor() as i64);
        let lo = first_ix.min(last_ix);
        let columns: Vec<f64> = (lo..=first_ix.max(last_ix) + 1)
            .map(|i| at(i, iy) * (1.0 - ty) + at(i, iy + 1) * ty)
            .collect();
        let top = columns.len() as i64 - 2;
        for (k, o) in out.iter_mut().enumerate() {
            let gx = g0 + k as f64 * step;
            let fx = gx.floor();
            let m = (fx as i64 - lo).clamp(0, top) as usize;
            let tx = gx - fx;
            *o = columns[m] * (1.0 - tx) + columns[m + 1] * tx;
        }
    }

    /// The heights of the cells estimated, metres, row by row.
    pub fn estimated_heights(&self) -> impl Iterator<Item = f64> + '_ {
        self.heights_m
            .iter()
            .filter(|h| h.is_finite())
            .map(|&h| h as f64)
    }

    /// How many cells were estimated.
    pub fn estimated(&self) -> usize {
        self.estimated_heights().count()
    }

    /// World x of the grid's left edge and y of its top edge.
    pub fn origin(&self) -> (f64, f64) {
        (
            self.c0 as f64 * self.cell_m,
            -(self.q0 as f64 * self.cell_m),
        )
    }
}

/// How a camera `h` from the nominal plane sees the back `z` above it: the ray to the
/// point of the back above a plane point `p` crosses the plane at `c + (p - c) * k`
/// from the camera's `c`, for the `k` this returns, `h / (h + z)`.
#[inline(always)]
pub fn plane_scale(h: f64, z: f64) -> f64 {
    h / (h + z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heights_are_bilinear_between_cell_centres_and_the_plane_off_the_grid() {
        let mut r = Relief::covering(0.1, [0.0, -0.2, 0.3, 0.0], 100).unwrap();
        assert_eq!((r.width, r.height, r.c0, r.q0), (3, 2, 0, 0));
        for (k, h) in r.heights_m.iter_mut().enumerate() {
            *h = 0.01 * k as f32;
        }
        let [x, y] = r.cell_centre(1, 0);
        assert!((x - 0.15).abs() < 1e-12 && (y + 0.05).abs() < 1e-12);
        assert!((r.height_at([0.15, -0.05]) - 0.01).abs() < 1e-7);
        // Half way between (1, 0) and (2, 1): the mean of the four around it.
        let mid = r.height_at([0.2, -0.1]);
        assert!(
            (mid - (0.01 + 0.02 + 0.04 + 0.05) / 4.0).abs() < 1e-7,
            "{mid}"
        );
        assert_eq!(r.height_at([5.0, 5.0]), 0.0);
        let mut row = [0.0; 9];
        r.row_heights(-0.03, 0.04, -0.07, &mut row);
        for (k, h) in row.iter().enumerate() {
            let direct = r.height_at([-0.03 + k as f64 * 0.04, -0.07]);
            assert!((h - direct).abs() < 1e-9, "{k}: {h} {direct}");
        }
        r.heights_m[1] = f32::NAN;
        assert!((r.height_at([0.15, -0.05])).abs() < 1e-12);
        assert_eq!(r.estimated(), 5);
        assert_eq!(r.cell_at([0.25, -0.15]), Some((2, 1)));
        assert_eq!(r.cell_at([0.35, -0.15]), None);
    }

    /// [`Relief::row_heights`] a point at a time: each point's cell found by `floor`.
    fn row_point_by_point(r: &Relief, x0: f64, dx: f64, y: f64, n: usize) -> Vec<f64> {
        let gy = -y / r.cell_m - 0.5 - r.q0 as f64;
        let (iy, ty) = (gy.floor() as i64, gy - gy.floor());
        let at = |i: i64, j: i64| r.node_height(i, j);
        let (step, g0) = (dx / r.cell_m, x0 / r.cell_m - 0.5 - r.c0 as f64);
        (0..n)
            .map(|k| {
                let gx = g0 + k as f64 * step;
                let (fx, tx) = (gx.floor(), gx - gx.floor());
                let column = |i: i64| at(i, iy) * (1.0 - ty) + at(i, iy + 1) * ty;
                column(fx as i64) * (1.0 - tx) + column(fx as i64 + 1) * tx
            })
            .collect()
    }

    #[test]
    fn a_row_s_heights_are_each_point_s_bit_for_bit() {
        let mut r = Relief::covering(0.1, [-1.0, -1.0, 1.0, 1.0], 1000).unwrap();
        let mut rng = crate::rng::Rng::new(3);
        for h in r.heights_m.iter_mut() {
            *h = (rng.uniform() * 0.2 - 0.1) as f32;
        }
        r.heights_m[7] = f32::NAN;
        // Rows across the grid, starting off it and leaving it, with steps that put
        // points on cell edges and many points in a cell, and rows that run backwards or
        // stand still.
        for (x0, dx, y, n) in [
            (-1.3, 0.005, -0.33, 600),
            (-0.95, 0.05, 0.41, 40),
            (0.05, 0.1, -0.05, 30),
            (0.3, 0.0037, 0.999, 500),
            (1.2, 0.01, 0.0, 10),
            (0.5, -0.01, 0.2, 100),
            (0.5, 0.0, 0.2, 5),
        ] {
            let mut row = vec![0.0; n];
            r.row_heights(x0, dx, y, &mut row);
            let want = row_point_by_point(&r, x0, dx, y, n);
            for (k, (got, want)) in row.iter().zip(&want).enumerate() {
                assert_eq!(got.to_bits(), want.to_bits(), "({x0}, {dx}, {y}) point {k}");
            }
            assert!(row.iter().any(|h| *h != 0.0) || x0 > 1.0);
        }
    }

    #[test]
    fn a_deeper_back_is_seen_nearer_the_camera_on_the_plane() {
        // A point 1 m from the camera, 2.5 m up, crosses the plane 2.4 m up at 0.96 m.
        assert!((plane_scale(2.4, 0.1) - 0.96).abs() < 1e-12);
        assert_eq!(plane_scale(2.4, 0.0), 1.0);
        assert!(Relief::covering(0.1, [0.0, 0.0, 1e6, 1e6], 1000).is_none());
    }
}
