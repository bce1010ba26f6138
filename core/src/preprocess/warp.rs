//! Undistort and project (spec §4.1): every mosaic pixel of a frame's footprint is
//! mapped back through the lens into the raw image and sampled bilinearly; pixels the
//! lens does not image are invalid. [`ProjectionTable`] holds a camera's ceiling-to-pixel
//! mapping (closed form for pinhole lenses, an interpolated table for fisheye).

use super::WarpedPatch;
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::grid::{PixelRect, box_rect, pixel_centre_in_world};
use crate::imageio::GrayImage;

/// A camera's ceiling-to-pixel mapping sampled on a coarse grid of ceiling points in the
/// camera's (forward, left) axes. The mapping is smooth, so bilinear interpolation of
/// this table reproduces the lens model to well under a hundredth of a pixel while
/// costing a few operations per mosaic pixel.
#[derive(Clone, Debug)]
pub struct ProjectionTable {
    /// Ceiling point of node (0, 0), camera axes, metres.
    pub(super) origin_in_camera: [f64; 2],
    pub(super) step_m: f64,
    pub(super) nx: usize,
    pub(super) ny: usize,
    /// `(u, v)` per node; NaN where the lens does not image the point.
    pub(super) uv: Vec<[f32; 2]>,
    pub(super) image_width: u32,
    pub(super) image_height: u32,
    /// Footprint bounding box in camera axes: `[x_min, y_min, x_max, y_max]`.
    pub footprint_in_camera: [f64; 4],
    /// For pinhole lenses the closed-form projection is cheaper than the table.
    pub(super) direct: Option<PinholeDirect>,
    /// Points outside this camera-axes rectangle are not used (see [`ProjectionTable::cropped`]).
    pub(super) crop: Option<[f64; 4]>,
    /// Points farther than this from the camera's axis, metres on the plane, are not
    /// used (see [`ProjectionTable::within_stretch`]).
    pub(super) radius_m: Option<f64>,
    /// The image rows `[first, end)` the footprint reads from.
    pub(super) source_rows: [u32; 2],
}

/// The pinhole projection of ceiling points in camera axes, in `f32`.
#[derive(Clone, Copy, Debug)]
pub(super) struct PinholeDirect {
    pub(super) inv_h: f32,
    pub(super) fx: f32,
    pub(super) fy: f32,
    pub(super) cx: f32,
    pub(super) cy: f32,
    pub(super) k: [f32; 5],
    pub(super) r2_max: f32,
    /// Crop in camera axes `[x_min, y_min, x_max, y_max]` (infinite when uncropped).
    pub(super) crop: [f32; 4],
}

impl ProjectionTable {
    /// Builds the table for a camera, with nodes every `step_m` metres.
    pub fn new(camera: &Camera, step_m: f64) -> ProjectionTable {
        let k = &camera.intrinsics;
        let (w, h) = (k.width as f64, k.height as f64);
        // The footprint: ceiling points of the image border.
        let mut bbox = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        let mut grow = |p: [f64; 2]| {
            bbox[0] = bbox[0].min(p[0]);
            bbox[1] = bbox[1].min(p[1]);
            bbox[2] = bbox[2].max(p[0]);
            bbox[3] = bbox[3].max(p[1]);
        };
        let n = 64;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            for pixel in [
                [t * w - 0.5, -0.5],
                [t * w - 0.5, h - 0.5],
                [-0.5, t * h - 0.5],
                [w - 0.5, t * h - 0.5],
                [w / 2.0, t * h],
                [t * w, h / 2.0],
            ] {
                if let Some(p) = camera.pixel_to_ceiling_in_camera(pixel) {
                    grow(p);
                }
            }
        }
        let limit = camera.ceiling_distance_m * k.max_radius().min(50.0);
        let bbox = [
            bbox[0].max(-limit),
            bbox[1].max(-limit),
            bbox[2].min(limit),
            bbox[3].min(limit),
        ];
        let origin = [bbox[0] - step_m, bbox[1] - step_m];
        let nx = (((bbox[2] - bbox[0]) / step_m).ceil() as usize + 3).max(2);
        let ny = (((bbox[3] - bbox[1]) / step_m).ceil() as usize + 3).max(2);
        let mut uv = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let p = [origin[0] + i as f64 * step_m, origin[1] + j as f64 * step_m];
                uv.push(match camera.ceiling_in_camera_to_pixel(p) {
                    Some([u, v]) => [u as f32, v as f32],
                    None => [f32::NAN, f32::NAN],
                });
            }
        }
        let direct = match k.lens {
            crate::camera::Lens::Pinhole(c) => Some(PinholeDirect {
                inv_h: (1.0 / camera.ceiling_distance_m) as f32,
                fx: k.fx as f32,
                fy: k.fy as f32,
                cx: k.cx as f32,
                cy: k.cy as f32,
                k: c.map(|v| v as f32),
                r2_max: k.max_radius().min(1e6).powi(2) as f32,
                crop: [
                    f32::NEG_INFINITY,
                    f32::NEG_INFINITY,
                    f32::INFINITY,
                    f32::INFINITY,
                ],
            }),
            crate::camera::Lens::Fisheye(_) => None,
        };
        ProjectionTable {
            direct,
            crop: None,
            radius_m: None,
            origin_in_camera: origin,
            step_m,
            nx,
            ny,
            uv,
            image_width: k.width,
            image_height: k.height,
            footprint_in_camera: bbox,
            source_rows: [0, k.height],
        }
    }

    /// Pixels `(u, v)` of the ceiling points `start + col * step` (camera axes) for
    /// every column of a row; NaN where the lens does not image the point.
    pub(super) fn project_row(
        &self,
        start: [f64; 2],
        step: [f64; 2],
        us: &mut [f32],
        vs: &mut [f32],
    ) {
        if let Some(d) = self.direct {
            super::simd::project_pinhole_row(&d, start, step, us, vs);
        } else {
            let row = self.table_row(start, step);
            let done = super::simd::lookup_row_head(self, &row, us, vs);
            self.lookup_row(&row, us, vs, done);
        }
    }

    /// A row of ceiling points in the table's node units ([`TableRow`]).
    pub(super) fn table_row(&self, start: [f64; 2], step: [f64; 2]) -> TableRow {
        let (o, s) = (self.origin_in_camera, self.step_m);
        let node = |v: f64, k: usize| ((v - o[k]) / s) as f32;
        let crop = match self.crop {
            Some([x0, y0, x1, y1]) => [node(x0, 0), node(y0, 1), node(x1, 0), node(y1, 1)],
            None => [
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::INFINITY,
            ],
        };
        let r2 = self
            .radius_m
            .map_or(f32::INFINITY, |r| ((r / s) * (r / s)) as f32);
        TableRow {
            g0: [node(start[0], 0), node(start[1], 1)],
            dg: [(step[0] / s) as f32, (step[1] / s) as f32],
            crop,
            axis: [node(0.0, 0), node(0.0, 1)],
            r2,
        }
    }

    /// The pixels of `row`'s columns `from..` (see [`TableRow`]); NaN where the lens
    /// does not image the point, or it is outside the crop or the radius.
    pub(super) fn lookup_row(&self, row: &TableRow, us: &mut [f32], vs: &mut [f32], from: usize) {
        for (col, (u, v)) in us.iter_mut().zip(vs.iter_mut()).enumerate().skip(from) {
            [*u, *v] = self.lookup_node(row, col);
        }
    }

    /// The pixel of `row`'s column `col`.
    #[inline]
    pub(super) fn lookup_node(&self, row: &TableRow, col: usize) -> [f32; 2] {
        let c = col as f32;
        let gx = row.g0[0] + c * row.dg[0];
        let gy = row.g0[1] + c * row.dg[1];
        let [x0, y0, x1, y1] = row.crop;
        // Also refuses NaN.
        if !(gx >= x0 && gx <= x1 && gy >= y0 && gy <= y1) {
            return [f32::NAN; 2];
        }
        let (ex, ey) = (gx - row.axis[0], gy - row.axis[1]);
        if ex * ex + ey * ey > row.r2 || !(gx >= 0.0 && gy >= 0.0) {
            return [f32::NAN; 2];
        }
        let (ix, iy) = (gx as usize, gy as usize);
        if ix + 1 >= self.nx || iy + 1 >= self.ny {
            return [f32::NAN; 2];
        }
        let (fx, fy) = (gx - ix as f32, gy - iy as f32);
        self.interpolate(iy * self.nx + ix, fx, fy)
    }

    /// The same mapping restricted to the central `width_m` × `height_m` of the
    /// ceiling in camera axes (forward × left): a query's matching window.
    pub fn cropped(&self, width_m: f64, height_m: f64) -> ProjectionTable {
        let mut t = self.clone();
        let [x0, y0, x1, y1] = self.footprint_in_camera;
        let (hx, hy) = (width_m / 2.0, height_m / 2.0);
        t.footprint_in_camera = [x0.max(-hx), y0.max(-hy), x1.min(hx), y1.min(hy)];
        t.crop = Some(t.footprint_in_camera);
        if let Some(d) = &mut t.direct {
            let c = t.footprint_in_camera;
            d.crop = [c[0] as f32, c[1] as f32, c[2] as f32, c[3] as f32];
        }
        // Image rows under the crop's border, which bounds them (the lens maps the
        // rectangle's inside to the inside of its image).
        let [x0, y0, x1, y1] = t.footprint_in_camera;
        let (mut v_lo, mut v_hi) = (f32::MAX, f32::MIN);
        let n = 64;
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let (x, y) = (x0 + s * (x1 - x0), y0 + s * (y1 - y0));
            for [cx, cy] in [[x, y0], [x, y1], [x0, y], [x1, y]] {
                let [_, v] = self.lookup(cx, cy);
                if v.is_finite() {
                    v_lo = v_lo.min(v);
                    v_hi = v_hi.max(v);
                }
            }
        }
        t.source_rows = if v_lo <= v_hi {
            let first = (v_lo.floor().max(0.0) as u32).min(self.image_height);
            let end = ((v_hi.ceil() + 2.0).max(0.0) as u32).min(self.image_height);
            [first, end.max(first)]
        } else {
            [0, self.image_height]
        };
        t
    }

    /// The same mapping restricted to the part of the ceiling this lens samples at most
    /// `max_stretch` times as coarsely as on its axis
    /// ([`crate::camera::Intrinsics::radius_within_stretch`]): a fisheye's outer ring,
    /// which sees the back at a grazing angle a few image pixels to the metre, is left
    /// out of the mosaic. Pinhole lenses sample the plane evenly and keep their whole
    /// image at the default stretch.
    pub fn within_stretch(&self, camera: &Camera, max_stretch: f64) -> ProjectionTable {
        let rho = camera.intrinsics.radius_within_stretch(max_stretch);
        let mut t = self.clone();
        if rho >= camera.intrinsics.max_radius() {
            return t;
        }
        let radius_m = camera.ceiling_distance_m * rho;
        if let Some(d) = &mut t.direct {
            d.r2_max = d.r2_max.min((rho * rho) as f32);
        }
        let [x0, y0, x1, y1] = t.footprint_in_camera;
        t.footprint_in_camera = [
            x0.max(-radius_m),
            y0.max(-radius_m),
            x1.min(radius_m),
            y1.min(radius_m),
        ];
        t.radius_m = Some(t.radius_m.map_or(radius_m, |r| r.min(radius_m)));
        t
    }

    /// The pixels of ceiling points in camera axes, one by one (the closed form for
    /// pinhole lenses, in vectors; the table for fisheye); NaN where not imaged.
    fn project_points(&self, xs: &[f64], ys: &[f64], us: &mut [f32], vs: &mut [f32]) {
        match &self.direct {
            Some(d) => super::simd::project_pinhole_points(d, xs, ys, us, vs),
            None => {
                let done = super::simd::lookup_points_head(self, xs, ys, us, vs);
                for (((u, v), &x), &y) in
                    us.iter_mut().zip(vs.iter_mut()).zip(xs).zip(ys).skip(done)
                {
                    [*u, *v] = self.lookup(x, y);
                }
            }
        }
    }

    /// The pixel at fractions `(fx, fy)` of the cell whose first node is `i` (both
    /// lookups' interpolation, in `f32`).
    #[inline]
    fn interpolate(&self, i: usize, fx: f32, fy: f32) -> [f32; 2] {
        let (a, b, c, d) = (
            self.uv[i],
            self.uv[i + 1],
            self.uv[i + self.nx],
            self.uv[i + self.nx + 1],
        );
        let top = [a[0] + (b[0] - a[0]) * fx, a[1] + (b[1] - a[1]) * fx];
        let bottom = [c[0] + (d[0] - c[0]) * fx, c[1] + (d[1] - c[1]) * fx];
        [
            top[0] + (bottom[0] - top[0]) * fy,
            top[1] + (bottom[1] - top[1]) * fy,
        ]
    }

    /// Interpolated pixel for a ceiling point in camera axes; NaN when not imaged.
    #[inline]
    pub(super) fn lookup(&self, x: f64, y: f64) -> [f32; 2] {
        if let Some([x0, y0, x1, y1]) = self.crop
            && !(x >= x0 && x <= x1 && y >= y0 && y <= y1)
        {
            return [f32::NAN; 2];
        }
        if let Some(r) = self.radius_m
            && x * x + y * y > r * r
        {
            return [f32::NAN; 2];
        }
        let gx = (x - self.origin_in_camera[0]) / self.step_m;
        let gy = (y - self.origin_in_camera[1]) / self.step_m;
        if !(gx >= 0.0 && gy >= 0.0) {
            return [f32::NAN; 2];
        }
        let (ix, iy) = (gx as usize, gy as usize);
        if ix + 1 >= self.nx || iy + 1 >= self.ny {
            return [f32::NAN; 2];
        }
        let (fx, fy) = ((gx - ix as f64) as f32, (gy - iy as f64) as f32);
        self.interpolate(iy * self.nx + ix, fx, fy)
    }
}

/// A row of ceiling points in a [`ProjectionTable`]'s node units, in `f32`: column
/// `col` is node `g0 + col * dg` (node `(0, 0)` at 0, a node step a unit), with the
/// table's crop, the camera's axis and the radius squared in the same units (the crop
/// infinite and the radius infinite where the table has none). A row of a mosaic or a
/// query patch is looked up in these units: no division a pixel, eight lanes a vector.
pub(super) struct TableRow {
    pub(super) g0: [f32; 2],
    pub(super) dg: [f32; 2],
    /// `[x_min, y_min, x_max, y_max]`.
    pub(super) crop: [f32; 4],
    pub(super) axis: [f32; 2],
    pub(super) r2: f32,
}

/// A row of ceiling points in `f32`: `(x0 + col * dx, y0 + col * dy)` in camera axes.
pub(super) struct PinholeRow {
    pub(super) x0: f32,
    pub(super) y0: f32,
    pub(super) dx: f32,
    pub(super) dy: f32,
}

impl PinholeRow {
    pub(super) fn new(start: [f64; 2], step: [f64; 2]) -> PinholeRow {
        PinholeRow {
            x0: start[0] as f32,
            y0: start[1] as f32,
            dx: step[0] as f32,
            dy: step[1] as f32,
        }
    }
}

/// The pixel of column `col` of `row`, NaN where the lens does not image it or it lies
/// outside the crop.
#[inline(always)]
pub(super) fn pinhole_at(d: &PinholeDirect, row: &PinholeRow, col: usize) -> [f32; 2] {
    let [k1, k2, p1, p2, k3] = d.k;
    let [cx0, cy0, cx1, cy1] = d.crop;
    let c = col as i32 as f32; // via i32: converts eight at a time
    let (x, y) = (row.x0 + c * row.dx, row.y0 + c * row.dy);
    let xn = x * d.inv_h;
    let yn = y * d.inv_h;
    let r2 = xn * xn + yn * yn;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn);
    let yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn;
    let ok = r2 <= d.r2_max && x >= cx0 && x <= cx1 && y >= cy0 && y <= cy1;
    if ok {
        [d.fx * xd + d.cx, d.fy * yd + d.cy]
    } else {
        [f32::NAN; 2]
    }
}

/// The closed-form pinhole projection of a row of ceiling points.
#[inline(always)]
pub(super) fn project_pinhole(
    d: &PinholeDirect,
    start: [f64; 2],
    step: [f64; 2],
    us: &mut [f32],
    vs: &mut [f32],
) {
    let row = PinholeRow::new(start, step);
    for (col, (u, v)) in us.iter_mut().zip(vs.iter_mut()).enumerate() {
        [*u, *v] = pinhole_at(d, &row, col);
    }
}

/// The closed-form pinhole projection of ceiling points one by one: each a row of one
/// point ([`pinhole_at`] of column 0).
#[inline(always)]
pub(super) fn project_pinhole_points(
    d: &PinholeDirect,
    xs: &[f64],
    ys: &[f64],
    us: &mut [f32],
    vs: &mut [f32],
) {
    for (((u, v), &x), &y) in us.iter_mut().zip(vs.iter_mut()).zip(xs).zip(ys) {
        [*u, *v] = pinhole_at(d, &PinholeRow::new([x, y], [0.0, 0.0]), 0);
    }
}

/// The mosaic-pixel rectangle a camera at `world_from_camera` can see.
pub fn footprint_rect(
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
) -> PixelRect {
    box_rect(table.footprint_in_camera, world_from_camera, resolution_m)
}

/// Undistorts and projects a frame onto the mosaic grid (inverse mapping, bilinear).
pub fn warp_to_mosaic(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
) -> WarpedPatch {
    let (mut value, mut valid) = (Vec::new(), Vec::new());
    let rect = warp_into(
        image,
        table,
        world_from_camera,
        resolution_m,
        &mut value,
        &mut valid,
    );
    WarpedPatch { rect, value, valid }
}

/// [`warp_to_mosaic`] into caller-owned buffers (resized), returning the rectangle.
pub fn warp_into(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    value: &mut Vec<u16>,
    valid: &mut Vec<u8>,
) -> PixelRect {
    warp_within_into(
        image,
        table,
        world_from_camera,
        resolution_m,
        None,
        value,
        valid,
    )
}

/// [`warp_into`] over the part of the footprint inside `within` (all of it where
/// `None`).
pub fn warp_within_into(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    within: Option<PixelRect>,
    value: &mut Vec<u16>,
    valid: &mut Vec<u8>,
) -> PixelRect {
    warp_on_back_into(
        image,
        table,
        world_from_camera,
        resolution_m,
        within,
        None,
        value,
        valid,
    )
}

/// A frame's view of the back where it is not the nominal plane: its relief and the
/// camera's distance to that plane.
#[derive(Clone, Copy, Debug)]
pub struct Back<'a> {
    pub relief: &'a crate::relief::Relief,
    pub ceiling_distance_m: f64,
}

/// [`warp_within_into`] onto the back (spec §4.3.1): each mosaic pixel is the point of
/// the back above it, sampled along the ray that meets it ([`crate::relief::plane_scale`]);
/// `None` is the nominal plane.
#[allow(clippy::too_many_arguments)]
pub fn warp_on_back_into(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    within: Option<PixelRect>,
    back: Option<Back<'_>>,
    value: &mut Vec<u16>,
    valid: &mut Vec<u8>,
) -> PixelRect {
    let footprint = footprint_rect(table, world_from_camera, resolution_m);
    let rect = match within {
        Some(within) => footprint.intersect(&within),
        None => footprint,
    };
    let (w, h) = (rect.width as usize, rect.height as usize);
    value.clear();
    value.resize(w * h, 0);
    valid.clear();
    valid.resize(w * h, 0);
    let camera_from_world = world_from_camera.inverse();
    let (s, c) = camera_from_world.theta.sin_cos();
    // Camera-axes position of a pixel centre is affine in (column, row).
    let start = camera_from_world.transform(pixel_centre_in_world(rect.c0, rect.q0, resolution_m));
    let d_col = [c * resolution_m, s * resolution_m];
    let d_row = [s * resolution_m, -c * resolution_m];
    let (iw, ih) = (table.image_width as usize, table.image_height as usize);
    let src = &image.data;
    warm_rows(src, iw, table.source_rows);
    let mut us = vec![0.0f32; w];
    let mut vs = vec![0.0f32; w];
    let mut heights: Vec<f64> = Vec::new();
    // Each column's index, as the points' arithmetic takes it.
    let mut columns: Vec<f64> = Vec::new();
    let (mut xs, mut ys): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    for row in 0..h {
        let row_start = [
            start[0] + d_row[0] * row as f64,
            start[1] + d_row[1] * row as f64,
        ];
        match back {
            None => table.project_row(row_start, d_col, &mut us, &mut vs),
            Some(back) => {
                // The camera sees the back above `p` where its ray crosses the plane,
                // `h / (h + z)` of the way from the camera: in camera axes, the pixel's
                // own position scaled by that.
                let p0 = pixel_centre_in_world(rect.c0, rect.q0 + row as i64, resolution_m);
                heights.resize(w, 0.0);
                back.relief
                    .row_heights(p0[0], resolution_m, p0[1], &mut heights);
                let h = back.ceiling_distance_m;
                xs.resize(w, 0.0);
                ys.resize(w, 0.0);
                if columns.len() != w {
                    columns = (0..w).map(|c| c as f64).collect();
                }
                crate::cpu::compiled_for_vectors(
                    #[inline(always)]
                    || {
                        for (((x, y), &z), &c) in
                            xs.iter_mut().zip(ys.iter_mut()).zip(&heights).zip(&columns)
                        {
                            let k = crate::relief::plane_scale(h, z);
                            *x = (row_start[0] + c * d_col[0]) * k;
                            *y = (row_start[1] + c * d_col[1]) * k;
                        }
                    },
                );
                table.project_points(&xs, &ys, &mut us, &mut vs);
            }
        }
        let out = &mut value[row * w..(row + 1) * w];
        let ok = &mut valid[row * w..(row + 1) * w];
        gather_row(src, iw, ih, &us, &vs, out, ok);
    }
    rect
}

/// Reads one pixel per cache line of the image rows `[first, end)`. The warp's
/// bilinear reads walk along lines through the image and stall on each cache line
/// not yet cached; a sequential pass streams the rows in first (and halves the warp
/// of a frame that is not already in cache).
fn warm_rows(src: &[u16], iw: usize, rows: [u32; 2]) {
    let lo = (rows[0] as usize).saturating_mul(iw).min(src.len());
    let hi = (rows[1] as usize).saturating_mul(iw).min(src.len()).max(lo);
    let mut acc = 0u16;
    for &x in src[lo..hi].iter().step_by(32) {
        acc = acc.wrapping_add(x);
    }
    std::hint::black_box(acc);
}

/// Bilinear samples of `src` (an `iw` × `ih` image in 8.8 fixed point) at `(us, vs)`;
/// points outside the image (or NaN) leave `out`/`ok` untouched. The vector kernel
/// does the leading columns where the processor has AVX2 (see [`super::simd`]).
pub(super) fn gather_row(
    src: &[u16],
    iw: usize,
    ih: usize,
    us: &[f32],
    vs: &[f32],
    out: &mut [u16],
    ok: &mut [u8],
) {
    let n = us.len().min(vs.len()).min(out.len()).min(ok.len());
    if iw < 2 || ih < 2 || src.len() < iw * ih {
        // No 2 × 2 neighbourhood to sample (the survey's checks refuse such images).
        return;
    }
    let done =
        super::simd::gather_row_head(src, iw, ih, &us[..n], &vs[..n], &mut out[..n], &mut ok[..n]);
    gather_row_scalar(src, iw, ih, us, vs, out, ok, done);
}

/// The scalar bilinear samples of columns `from..` (see [`gather_row`]); the image must
/// be at least 2 × 2.
#[allow(clippy::too_many_arguments)]
pub(super) fn gather_row_scalar(
    src: &[u16],
    iw: usize,
    ih: usize,
    us: &[f32],
    vs: &[f32],
    out: &mut [u16],
    ok: &mut [u8],
    from: usize,
) {
    let n = us.len().min(vs.len()).min(out.len()).min(ok.len());
    if iw < 2 || ih < 2 || src.len() < iw * ih {
        return;
    }
    let (umax, vmax) = ((iw - 1) as f32, (ih - 1) as f32);
    for col in from..n {
        let (u, v) = (us[col], vs[col]);
        if !(u >= 0.0 && v >= 0.0 && u <= umax && v <= vmax) {
            continue;
        }
        let (u0, v0) = ((u as usize).min(iw - 2), (v as usize).min(ih - 2));
        let (fu, fv) = (u - u0 as f32, v - v0 as f32);
        let i = v0 * iw + u0;
        let (a, b, c, d) = (
            src[i] as f32,
            src[i + 1] as f32,
            src[i + iw] as f32,
            src[i + iw + 1] as f32,
        );
        let top = a + (b - a) * fu;
        let bottom = c + (d - c) * fu;
        out[col] = (top + (bottom - top) * fv + 0.5) as u16;
        ok[col] = 1;
    }
}
