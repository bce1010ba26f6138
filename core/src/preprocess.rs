//! Per-frame preprocessing (spec §4.1): undistort and project a frame onto the ceiling
//! plane at the mosaic resolution in one inverse-mapping pass (bilinear; pixels outside
//! the source image are invalid), then patch-normalise it (the first paper's
//! Algorithm 1) with the box mean taken over valid pixels only, in O(1) per pixel.

use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::imageio::GrayImage;

/// The mid-grey of patch normalisation (`2^7 - 1`).
pub const I0: f32 = 127.0;

/// A rectangle of mosaic pixels in a level's global pixel grid: column `c0..c0+width`,
/// row `q0..q0+height`. Pixel `(c, q)` has its centre at world
/// `((c + 0.5) r, -(q + 0.5) r)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelRect {
    pub c0: i64,
    pub q0: i64,
    pub width: u32,
    pub height: u32,
}

impl PixelRect {
    pub fn is_empty(&self) -> bool {
        self.width == 0 || self.height == 0
    }

    /// Keys `(tx, ty)` of the `tile_px`-square tiles the rectangle touches, row by row.
    pub fn tile_keys(&self, tile_px: i64) -> Vec<(i64, i64)> {
        if self.is_empty() || tile_px <= 0 {
            return Vec::new();
        }
        let (c1, q1) = (self.c0 + self.width as i64, self.q0 + self.height as i64);
        let mut keys = Vec::new();
        for ty in self.q0.div_euclid(tile_px)..=(q1 - 1).div_euclid(tile_px) {
            for tx in self.c0.div_euclid(tile_px)..=(c1 - 1).div_euclid(tile_px) {
                keys.push((tx, ty));
            }
        }
        keys
    }

    pub fn union(&self, other: &PixelRect) -> PixelRect {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        let c0 = self.c0.min(other.c0);
        let q0 = self.q0.min(other.q0);
        let c1 = (self.c0 + self.width as i64).max(other.c0 + other.width as i64);
        let q1 = (self.q0 + self.height as i64).max(other.q0 + other.height as i64);
        PixelRect {
            c0,
            q0,
            width: (c1 - c0) as u32,
            height: (q1 - q0) as u32,
        }
    }
}

/// World position of a mosaic pixel centre.
#[inline]
pub fn pixel_centre_in_world(c: i64, q: i64, resolution_m: f64) -> [f64; 2] {
    [
        (c as f64 + 0.5) * resolution_m,
        -(q as f64 + 0.5) * resolution_m,
    ]
}

/// A camera's ceiling-to-pixel mapping sampled on a coarse grid of ceiling points in the
/// camera's (forward, left) axes. The mapping is smooth, so bilinear interpolation of
/// this table reproduces the lens model to well under a hundredth of a pixel while
/// costing a few operations per mosaic pixel.
#[derive(Clone, Debug)]
pub struct ProjectionTable {
    /// Ceiling point of node (0, 0), camera axes, metres.
    origin_in_camera: [f64; 2],
    step_m: f64,
    nx: usize,
    ny: usize,
    /// `(u, v)` per node; NaN where the lens does not image the point.
    uv: Vec<[f32; 2]>,
    image_width: u32,
    image_height: u32,
    /// Footprint bounding box in camera axes: `[x_min, y_min, x_max, y_max]`.
    pub footprint_in_camera: [f64; 4],
    /// For pinhole lenses the closed-form projection is cheaper than the table.
    direct: Option<PinholeDirect>,
    /// Points outside this camera-axes rectangle are not used (see [`ProjectionTable::cropped`]).
    crop: Option<[f64; 4]>,
    /// The image rows `[first, end)` the footprint reads from.
    source_rows: [u32; 2],
}

/// The pinhole projection of ceiling points in camera axes, in `f32`.
#[derive(Clone, Copy, Debug)]
struct PinholeDirect {
    inv_h: f32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    k: [f32; 5],
    r2_max: f32,
    /// Crop in camera axes `[x_min, y_min, x_max, y_max]` (infinite when uncropped).
    crop: [f32; 4],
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
    fn project_row(&self, start: [f64; 2], step: [f64; 2], us: &mut [f32], vs: &mut [f32]) {
        if let Some(d) = self.direct {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected just above.
                return unsafe { project_pinhole_avx512(&d, start, step, us, vs) };
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: both features were detected just above.
                return unsafe { project_pinhole_avx2(&d, start, step, us, vs) };
            }
            project_pinhole(&d, start, step, us, vs);
        } else {
            for (col, (u, v)) in us.iter_mut().zip(vs.iter_mut()).enumerate() {
                let c = col as f64;
                let [pu, pv] = self.lookup(start[0] + c * step[0], start[1] + c * step[1]);
                *u = pu;
                *v = pv;
            }
        }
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

    /// Interpolated pixel for a ceiling point in camera axes; NaN when not imaged.
    #[inline]
    fn lookup(&self, x: f64, y: f64) -> [f32; 2] {
        if let Some([x0, y0, x1, y1]) = self.crop
            && !(x >= x0 && x <= x1 && y >= y0 && y <= y1)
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
        let i = iy * self.nx + ix;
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
}

/// The closed-form pinhole projection of a row of ceiling points.
#[inline(always)]
fn project_pinhole(
    d: &PinholeDirect,
    start: [f64; 2],
    step: [f64; 2],
    us: &mut [f32],
    vs: &mut [f32],
) {
    let (x0, y0, dx, dy) = (
        start[0] as f32,
        start[1] as f32,
        step[0] as f32,
        step[1] as f32,
    );
    let [k1, k2, p1, p2, k3] = d.k;
    let [cx0, cy0, cx1, cy1] = d.crop;
    for (col, (u, v)) in us.iter_mut().zip(vs.iter_mut()).enumerate() {
        let c = col as i32 as f32; // via i32: converts eight at a time
        let (x, y) = (x0 + c * dx, y0 + c * dy);
        let xn = x * d.inv_h;
        let yn = y * d.inv_h;
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn);
        let yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn;
        let ok = r2 <= d.r2_max && x >= cx0 && x <= cx1 && y >= cy0 && y <= cy1;
        *u = if ok { d.fx * xd + d.cx } else { f32::NAN };
        *v = if ok { d.fy * yd + d.cy } else { f32::NAN };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
/// Sixteen lanes and twice the registers where the processor has AVX-512.
///
/// # Safety
/// The processor must support AVX-512F.
unsafe fn project_pinhole_avx512(
    d: &PinholeDirect,
    start: [f64; 2],
    step: [f64; 2],
    us: &mut [f32],
    vs: &mut [f32],
) {
    project_pinhole(d, start, step, us, vs)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
/// # Safety
/// The processor must support AVX2 and FMA.
unsafe fn project_pinhole_avx2(
    d: &PinholeDirect,
    start: [f64; 2],
    step: [f64; 2],
    us: &mut [f32],
    vs: &mut [f32],
) {
    project_pinhole(d, start, step, us, vs)
}

/// A frame warped onto the mosaic grid: values (0–255 scale in 8.8 fixed point, as in
/// [`GrayImage`]) and validity per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct WarpedPatch {
    pub rect: PixelRect,
    pub value: Vec<u16>,
    pub valid: Vec<u8>,
}

/// The patch-normalised frame on the mosaic grid, ready to add to a mosaic.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedFrame {
    pub rect: PixelRect,
    pub value: Vec<u8>,
    pub valid: Vec<u8>,
}

/// The mosaic-pixel rectangle a camera at `world_from_camera` can see.
pub fn footprint_rect(
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
) -> PixelRect {
    box_rect(table.footprint_in_camera, world_from_camera, resolution_m)
}

/// The mosaic-pixel rectangle covering a box `[x_min, y_min, x_max, y_max]` given in
/// camera axes, for a camera at `world_from_camera`.
pub fn box_rect(
    box_in_camera: [f64; 4],
    world_from_camera: &Pose2,
    resolution_m: f64,
) -> PixelRect {
    let [x0, y0, x1, y1] = box_in_camera;
    let mut lo = [f64::MAX; 2];
    let mut hi = [f64::MIN; 2];
    for corner in [[x0, y0], [x1, y0], [x0, y1], [x1, y1]] {
        let p = world_from_camera.transform(corner);
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    let c0 = (lo[0] / resolution_m).floor() as i64;
    let c1 = (hi[0] / resolution_m).ceil() as i64;
    let q0 = (-hi[1] / resolution_m).floor() as i64;
    let q1 = (-lo[1] / resolution_m).ceil() as i64;
    PixelRect {
        c0,
        q0,
        width: (c1 - c0).max(0) as u32,
        height: (q1 - q0).max(0) as u32,
    }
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
    let rect = footprint_rect(table, world_from_camera, resolution_m);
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
    for row in 0..h {
        let row_start = [
            start[0] + d_row[0] * row as f64,
            start[1] + d_row[1] * row as f64,
        ];
        table.project_row(row_start, d_col, &mut us, &mut vs);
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
/// points outside the image (or NaN) leave `out`/`ok` untouched. Uses AVX2 gathers
/// where the processor has them.
fn gather_row(
    src: &[u16],
    iw: usize,
    ih: usize,
    us: &[f32],
    vs: &[f32],
    out: &mut [u16],
    ok: &mut [u8],
) {
    let n = us.len().min(vs.len()).min(out.len()).min(ok.len());
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if iw >= 2
        && ih >= 2
        && src.len() == iw * ih
        && iw * ih < i32::MAX as usize / 2
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: AVX2 and FMA are present (checked above) and the image is exactly iw × ih.
        done = unsafe {
            simd::gather_row_avx2(src, iw, ih, &us[..n], &vs[..n], &mut out[..n], &mut ok[..n])
        };
    }
    let (umax, vmax) = ((iw - 1) as f32, (ih - 1) as f32);
    for col in done..n {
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

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    /// [`super::output_row`] eight pixels at a time, with the same operations in the same
    /// order (so the same bytes); returns how many leading pixels it did.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn output_row_avx2(
        vals: &[u16],
        oks: &[u8],
        vs: &[u32],
        vc: &[u32],
        gamma: f32,
        dst: &mut [u8],
    ) -> usize {
        let len = vals
            .len()
            .min(oks.len())
            .min(vs.len())
            .min(vc.len())
            .min(dst.len());
        let n = len / 8 * 8;
        let (i0, g, scale) = (
            _mm256_set1_ps(super::I0),
            _mm256_set1_ps(gamma),
            _mm256_set1_ps(1.0 / 256.0),
        );
        let (lo, hi, half) = (
            _mm256_setzero_ps(),
            _mm256_set1_ps(255.0),
            _mm256_set1_ps(0.5),
        );
        let one = _mm256_set1_epi32(1);
        let mut i = 0;
        while i < n {
            // SAFETY: i + 8 <= n <= every slice's length.
            let (x, ok, s, c) = unsafe {
                (
                    _mm_loadu_si128(vals.as_ptr().add(i) as *const __m128i),
                    _mm_loadl_epi64(oks.as_ptr().add(i) as *const __m128i),
                    _mm256_loadu_si256(vs.as_ptr().add(i) as *const __m256i),
                    _mm256_loadu_si256(vc.as_ptr().add(i) as *const __m256i),
                )
            };
            // Window sums stay below 2^31, so the signed conversions are exact as
            // the scalar `u32 as f32`.
            let mean = _mm256_div_ps(
                _mm256_cvtepi32_ps(s),
                _mm256_cvtepi32_ps(_mm256_max_epi32(c, one)),
            );
            let xf = _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(x));
            let y = _mm256_add_ps(
                i0,
                _mm256_mul_ps(_mm256_mul_ps(g, _mm256_sub_ps(xf, mean)), scale),
            );
            let y = _mm256_add_ps(_mm256_min_ps(_mm256_max_ps(y, lo), hi), half);
            let y = _mm256_cvttps_epi32(y);
            let packed16 = _mm256_packus_epi32(y, y);
            let packed16 = _mm256_permute4x64_epi64::<0b11_01_10_00>(packed16);
            let packed8 = _mm_packus_epi16(
                _mm256_castsi256_si128(packed16),
                _mm256_castsi256_si128(packed16),
            );
            let valid =
                _mm_cmpeq_epi8(_mm_cmpeq_epi8(ok, _mm_setzero_si128()), _mm_setzero_si128());
            let out = _mm_and_si128(packed8, valid);
            // SAFETY: as for the loads.
            unsafe { _mm_storel_epi64(dst.as_mut_ptr().add(i) as *mut __m128i, out) };
            i += 8;
        }
        n
    }

    /// [`super::prefix_row`] sixteen pixels at a time: a scan in four shifted adds,
    /// plus the running total of the pixels before. Returns how many leading pixels it
    /// did and the two totals there.
    ///
    /// # Safety
    /// The processor must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn prefix_row_avx512(
        vals: &[u16],
        oks: &[u8],
        ps: &mut [u32],
        pc: &mut [u32],
    ) -> (usize, u32, u32) {
        let n = vals.len().min(oks.len()).min(ps.len()).min(pc.len()) / 16 * 16;
        let zero = _mm512_setzero_si512();
        let last = _mm512_set1_epi32(15);
        let scan = |x: __m512i| {
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<15>(x, zero));
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<14>(x, zero));
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<12>(x, zero));
            _mm512_add_epi32(x, _mm512_alignr_epi32::<8>(x, zero))
        };
        let (mut carry_s, mut carry_c) = (zero, zero);
        let mut i = 0;
        while i < n {
            // SAFETY: i + 16 <= n <= every slice's length.
            let (x, ok) = unsafe {
                (
                    _mm512_cvtepu16_epi32(_mm256_loadu_si256(
                        vals.as_ptr().add(i) as *const __m256i
                    )),
                    _mm512_cvtepu8_epi32(_mm_loadu_si128(oks.as_ptr().add(i) as *const __m128i)),
                )
            };
            let x = _mm512_maskz_mov_epi32(_mm512_test_epi32_mask(ok, ok), x);
            let s = _mm512_add_epi32(scan(x), carry_s);
            let c = _mm512_add_epi32(scan(ok), carry_c);
            // SAFETY: as for the loads.
            unsafe {
                _mm512_storeu_si512(ps.as_mut_ptr().add(i) as *mut __m512i, s);
                _mm512_storeu_si512(pc.as_mut_ptr().add(i) as *mut __m512i, c);
            }
            carry_s = _mm512_permutexvar_epi32(last, s);
            carry_c = _mm512_permutexvar_epi32(last, c);
            i += 16;
        }
        let lane = |v: __m512i| _mm_cvtsi128_si32(_mm512_castsi512_si128(v)) as u32;
        (n, lane(carry_s), lane(carry_c))
    }

    /// Eight bilinear samples at a time with AVX2 gathers: one 32-bit gather fetches
    /// two horizontally adjacent 16-bit pixels. Returns how many leading columns it did
    /// (a multiple of 8); the caller does the rest.
    ///
    /// # Safety
    /// The processor must support AVX2 and FMA, and `src.len() == iw * ih` with
    /// `iw, ih >= 2` and `2 * iw * ih < i32::MAX`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gather_row_avx2(
        src: &[u16],
        iw: usize,
        ih: usize,
        us: &[f32],
        vs: &[f32],
        out: &mut [u16],
        ok: &mut [u8],
    ) -> usize {
        let n = us.len() / 8 * 8;
        let zero = _mm256_setzero_ps();
        let half = _mm256_set1_ps(0.5);
        let umax = _mm256_set1_ps((iw - 1) as f32);
        let vmax = _mm256_set1_ps((ih - 1) as f32);
        let umax_i = _mm256_set1_epi32(iw as i32 - 2);
        let vmax_i = _mm256_set1_epi32(ih as i32 - 2);
        let stride = _mm256_set1_epi32(iw as i32);
        let low16 = _mm256_set1_epi32(0xffff);
        let row0 = src.as_ptr() as *const i32;
        // SAFETY: iw < src.len(), so the pointer stays inside the slice.
        let row1 = unsafe { src.as_ptr().add(iw) } as *const i32;
        let mut col = 0;
        while col < n {
            // SAFETY: col + 8 <= n <= the slices' lengths.
            let u = unsafe { _mm256_loadu_ps(us.as_ptr().add(col)) };
            let v = unsafe { _mm256_loadu_ps(vs.as_ptr().add(col)) };
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(u, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(v, zero),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LE_OQ>(u, umax),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(v, vmax),
                ),
            );
            let mask = _mm256_movemask_ps(inside);
            if mask != 0 {
                let uc = _mm256_and_ps(u, inside);
                let vc = _mm256_and_ps(v, inside);
                let u0 = _mm256_min_epi32(_mm256_cvttps_epi32(uc), umax_i);
                let v0 = _mm256_min_epi32(_mm256_cvttps_epi32(vc), vmax_i);
                let fu = _mm256_sub_ps(uc, _mm256_cvtepi32_ps(u0));
                let fv = _mm256_sub_ps(vc, _mm256_cvtepi32_ps(v0));
                let idx = _mm256_add_epi32(_mm256_mullo_epi32(v0, stride), u0);
                // SAFETY: 0 <= u0 <= iw-2 and 0 <= v0 <= ih-2, so the 4 bytes at pixel
                // idx (pixels idx, idx+1) and at idx+iw (idx+iw, idx+iw+1) lie in src.
                // Scalar loads beat the gather instruction on processors where it is
                // microcoded, and cost little elsewhere.
                let mut lanes = [0i32; 8];
                // SAFETY: lanes holds exactly eight i32.
                unsafe { _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, idx) };
                let pair = |base: *const i32, k: usize| {
                    // SAFETY: as above, every lane's index is a valid pair offset.
                    unsafe {
                        (base as *const u8)
                            .add(2 * lanes[k] as usize)
                            .cast::<i32>()
                            .read_unaligned()
                    }
                };
                let top_pair = _mm256_setr_epi32(
                    pair(row0, 0),
                    pair(row0, 1),
                    pair(row0, 2),
                    pair(row0, 3),
                    pair(row0, 4),
                    pair(row0, 5),
                    pair(row0, 6),
                    pair(row0, 7),
                );
                let bottom_pair = _mm256_setr_epi32(
                    pair(row1, 0),
                    pair(row1, 1),
                    pair(row1, 2),
                    pair(row1, 3),
                    pair(row1, 4),
                    pair(row1, 5),
                    pair(row1, 6),
                    pair(row1, 7),
                );
                let a = _mm256_cvtepi32_ps(_mm256_and_si256(top_pair, low16));
                let b = _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(top_pair));
                let c = _mm256_cvtepi32_ps(_mm256_and_si256(bottom_pair, low16));
                let d = _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(bottom_pair));
                let top = _mm256_fmadd_ps(_mm256_sub_ps(b, a), fu, a);
                let bottom = _mm256_fmadd_ps(_mm256_sub_ps(d, c), fu, c);
                let value = _mm256_fmadd_ps(_mm256_sub_ps(bottom, top), fv, top);
                // Eight samples (each below 65 536) as u16, in order; blended into
                // the outputs where inside.
                let samples = _mm256_cvttps_epi32(_mm256_add_ps(value, half));
                let packed = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(
                    samples, samples,
                ));
                let inside16 = _mm256_castsi256_si128(_mm256_permute4x64_epi64::<0b11_01_10_00>(
                    _mm256_packs_epi32(_mm256_castps_si256(inside), _mm256_castps_si256(inside)),
                ));
                let inside8 = _mm_packs_epi16(inside16, inside16);
                // SAFETY: col + 8 <= n <= the lengths of out and ok.
                unsafe {
                    let out_ptr = out.as_mut_ptr().add(col) as *mut __m128i;
                    let old = _mm_loadu_si128(out_ptr);
                    _mm_storeu_si128(
                        out_ptr,
                        _mm_blendv_epi8(old, _mm256_castsi256_si128(packed), inside16),
                    );
                    let ok_ptr = ok.as_mut_ptr().add(col) as *mut i64;
                    let old_ok = _mm_loadl_epi64(ok_ptr as *const __m128i);
                    let new_ok = _mm_blendv_epi8(old_ok, _mm_set1_epi8(1), inside8);
                    _mm_storel_epi64(ok_ptr as *mut __m128i, new_ok);
                }
            }
            col += 8;
        }
        n
    }
}

/// Scratch buffers for [`patch_normalise_into`], reused across frames.
#[derive(Default)]
pub struct NormaliseScratch {
    prefix_s: Vec<u32>,
    prefix_c: Vec<u32>,
    hs: Vec<u32>,
    hc: Vec<u32>,
    vs: Vec<u32>,
    vc: Vec<u32>,
}

/// Patch normalisation (Algorithm 1): `clamp(I0 + gamma * (I - mean), 0, 255)` with the
/// mean over the valid pixels of the `l_patch` × `l_patch` window (clipped at the
/// patch border), by separable window sums.
pub fn patch_normalise(
    value: &[f32],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
) -> Vec<u8> {
    let fixed: Vec<u16> = value
        .iter()
        .map(|&v| (v * 256.0).round().clamp(0.0, 65535.0) as u16)
        .collect();
    let mut out = Vec::new();
    patch_normalise_into(
        &fixed,
        valid,
        width,
        height,
        l_patch,
        gamma,
        &mut NormaliseScratch::default(),
        &mut out,
    );
    out
}

/// [`patch_normalise`] on 8.8 fixed-point values (sums in exact integers) into a
/// caller-owned output, with reusable scratch. Compiled for AVX2 too and chosen at
/// run time where the processor has it.
#[allow(clippy::too_many_arguments)]
pub fn patch_normalise_into(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the feature was detected just above.
        return unsafe {
            normalise_avx512(value, valid, width, height, l_patch, gamma, scratch, out)
        };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: both features were detected just above.
        return unsafe {
            normalise_avx2(value, valid, width, height, l_patch, gamma, scratch, out)
        };
    }
    normalise_impl(value, valid, width, height, l_patch, gamma, scratch, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
/// # Safety
/// The processor must support AVX-512F.
unsafe fn normalise_avx512(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    normalise_impl(value, valid, width, height, l_patch, gamma, scratch, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
/// # Safety
/// The processor must support AVX2 and FMA.
unsafe fn normalise_avx2(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    normalise_impl(value, valid, width, height, l_patch, gamma, scratch, out)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn normalise_impl(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    let n = width * height;
    out.clear();
    out.resize(n, 0);
    if n == 0 || value.len() < n || valid.len() < n {
        return;
    }
    let r = l_patch / 2;
    // Rows stream through a ring of 2r+1 rows of horizontal window sums, so the
    // working set stays in cache whatever the patch size.
    let ring = (2 * r + 1).min(height);
    let sc = scratch;
    sc.hs.clear();
    sc.hs.resize(ring * width, 0);
    sc.hc.clear();
    sc.hc.resize(ring * width, 0);
    sc.prefix_s.resize(width + 1, 0);
    sc.prefix_c.resize(width + 1, 0);
    sc.vs.clear();
    sc.vs.resize(width, 0);
    sc.vc.clear();
    sc.vc.resize(width, 0);
    let horizontal = |row: usize, sc: &mut NormaliseScratch| {
        let base = row * width;
        let (vals, oks) = (&value[base..base + width], &valid[base..base + width]);
        prefix_row(vals, oks, &mut sc.prefix_s[1..], &mut sc.prefix_c[1..]);
        let slot = (row % ring) * width;
        let (ps, pc) = (&sc.prefix_s, &sc.prefix_c);
        let (hs, hc) = (
            &mut sc.hs[slot..slot + width],
            &mut sc.hc[slot..slot + width],
        );
        // Interior columns have full windows: a vectorisable difference of prefixes.
        let inner = width.saturating_sub(2 * r);
        if width > 2 * r {
            let (hi_s, lo_s) = (&ps[2 * r + 1..2 * r + 1 + inner], &ps[..inner]);
            let (hi_c, lo_c) = (&pc[2 * r + 1..2 * r + 1 + inner], &pc[..inner]);
            for (((o, a), b), ((oc, ac), bc)) in hs[r..r + inner]
                .iter_mut()
                .zip(hi_s)
                .zip(lo_s)
                .zip(hc[r..r + inner].iter_mut().zip(hi_c).zip(lo_c))
            {
                *o = a - b;
                *oc = ac - bc;
            }
        }
        for col in (0..r.min(width)).chain((r + inner).max(r.min(width))..width) {
            let lo = col.saturating_sub(r);
            let hi = (col + r + 1).min(width);
            hs[col] = ps[hi] - ps[lo];
            hc[col] = pc[hi] - pc[lo];
        }
    };
    for row in 0..r.min(height) {
        horizontal(row, sc);
        let slot = (row % ring) * width;
        add_rows(
            &mut sc.vs,
            &mut sc.vc,
            &sc.hs[slot..slot + width],
            &sc.hc[slot..slot + width],
        );
    }
    for row in 0..height {
        if row > r {
            // Leaves the window; its slot is about to be reused by row + r.
            let slot = ((row - r - 1) % ring) * width;
            let (hs, hc) = (&sc.hs[slot..slot + width], &sc.hc[slot..slot + width]);
            for ((s, c), (a, b)) in sc
                .vs
                .iter_mut()
                .zip(sc.vc.iter_mut())
                .zip(hs.iter().zip(hc))
            {
                *s -= a;
                *c -= b;
            }
        }
        let add = row + r;
        if add < height {
            horizontal(add, sc);
            let slot = (add % ring) * width;
            add_rows(
                &mut sc.vs,
                &mut sc.vc,
                &sc.hs[slot..slot + width],
                &sc.hc[slot..slot + width],
            );
        }
        let base = row * width;
        let (vals, oks, dst) = (
            &value[base..base + width],
            &valid[base..base + width],
            &mut out[base..base + width],
        );
        output_row(vals, oks, &sc.vs, &sc.vc, gamma, dst);
    }
}

/// Running sums along a row: `ps[i]` of the valid values up to pixel `i`, `pc[i]` of
/// the validity flags. Sixteen pixels at a time with an in-register scan where the
/// processor has AVX-512 (the same integers).
#[inline(always)]
fn prefix_row(vals: &[u16], oks: &[u8], ps: &mut [u32], pc: &mut [u32]) {
    let (mut done, mut s, mut c) = (0, 0u32, 0u32);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the feature was detected just above.
        (done, s, c) = unsafe { simd::prefix_row_avx512(vals, oks, ps, pc) };
    }
    let rest = ps[done..].iter_mut().zip(pc[done..].iter_mut());
    for ((ps, pc), (&x, &ok)) in rest.zip(vals[done..].iter().zip(&oks[done..])) {
        s += if ok != 0 { x as u32 } else { 0 };
        c += ok as u32;
        *ps = s;
        *pc = c;
    }
}

/// The normalised values of one row from its window sums: `clamp(I0 + gamma * (x -
/// mean), 0, 255)` rounded half up, 0 where invalid.
#[inline(always)]
fn output_row(vals: &[u16], oks: &[u8], vs: &[u32], vc: &[u32], gamma: f32, dst: &mut [u8]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 is present (checked above).
        done = unsafe { simd::output_row_avx2(vals, oks, vs, vc, gamma, dst) };
    }
    for ((d, (&x, &ok)), (&s, &c)) in dst[done..]
        .iter_mut()
        .zip(vals[done..].iter().zip(&oks[done..]))
        .zip(vs[done..].iter().zip(&vc[done..]))
    {
        let mean = s as f32 / (c.max(1) as f32);
        // Round half up by truncation after clamping (cheaper than `round`).
        let y = ((I0 + gamma * (x as f32 - mean) * (1.0 / 256.0)).clamp(0.0, 255.0) + 0.5) as u8;
        *d = if ok != 0 { y } else { 0 };
    }
}

#[inline]
fn add_rows(vs: &mut [u32], vc: &mut [u32], hs: &[u32], hc: &[u32]) {
    for ((s, c), (a, b)) in vs.iter_mut().zip(vc.iter_mut()).zip(hs.iter().zip(hc)) {
        *s += a;
        *c += b;
    }
}

struct PrepareScratch {
    value: Vec<u16>,
    normalise: NormaliseScratch,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<PrepareScratch> =
        std::cell::RefCell::new(PrepareScratch { value: Vec::new(), normalise: NormaliseScratch::default() });
}

/// Both steps: a frame ready for the mosaic. `reuse` may hand in the buffers of a
/// frame already added, to save allocating them again.
pub fn prepare_frame(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    l_patch: u32,
    gamma: f64,
    reuse: Option<PreparedFrame>,
) -> PreparedFrame {
    let (mut out, mut valid) = match reuse {
        Some(f) => (f.value, f.valid),
        None => (Vec::new(), Vec::new()),
    };
    let rect = SCRATCH.with(|cell| {
        let mut guard = cell.borrow_mut();
        let scratch = &mut *guard;
        let rect = warp_into(
            image,
            table,
            world_from_camera,
            resolution_m,
            &mut scratch.value,
            &mut valid,
        );
        let (w, h) = (rect.width as usize, rect.height as usize);
        patch_normalise_into(
            &scratch.value,
            &valid,
            w,
            h,
            l_patch as usize,
            gamma as f32,
            &mut scratch.normalise,
            &mut out,
        );
        rect
    });
    PreparedFrame {
        rect,
        value: out,
        valid,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Lens};

    /// Reference box mean over valid pixels, by brute force.
    fn brute(value: &[f32], valid: &[u8], w: usize, h: usize, l: usize, gamma: f32) -> Vec<u8> {
        let r = l as i64 / 2;
        let mut out = vec![0u8; w * h];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let i = (y as usize) * w + x as usize;
                if valid[i] == 0 {
                    continue;
                }
                let (mut s, mut c) = (0.0f64, 0.0f64);
                for yy in (y - r).max(0)..=(y + r).min(h as i64 - 1) {
                    for xx in (x - r).max(0)..=(x + r).min(w as i64 - 1) {
                        let j = yy as usize * w + xx as usize;
                        if valid[j] != 0 {
                            s += value[j] as f64;
                            c += 1.0;
                        }
                    }
                }
                out[i] = (127.0 + gamma as f64 * (value[i] as f64 - s / c))
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    #[test]
    fn constant_image_normalises_to_mid_grey() {
        let (w, h) = (9, 7);
        let out = patch_normalise(&vec![42.0; w * h], &vec![1; w * h], w, h, 3, 2.0);
        assert!(out.iter().all(|&v| v == 127));
    }

    #[test]
    fn step_edge_hand_computed() {
        // One row: 10 10 10 40 40 40, window 3, gamma 2.
        let value = [10.0, 10.0, 10.0, 40.0, 40.0, 40.0];
        let out = patch_normalise(&value, &[1; 6], 6, 1, 3, 2.0);
        // Means: 10, 10, 20, 30, 40, 40 (the border windows are clipped).
        assert_eq!(out, vec![127, 127, 107, 147, 127, 127]);
    }

    #[test]
    fn invalid_pixels_do_not_enter_the_mean() {
        // The middle pixel is invalid and holds a huge value that must be ignored.
        let value = [100.0, 100.0, 9999.0, 100.0, 100.0];
        let valid = [1, 1, 0, 1, 1];
        let out = patch_normalise(&value, &valid, 5, 1, 3, 3.0);
        assert_eq!(out, vec![127, 127, 0, 127, 127]);
    }

    #[test]
    fn clamps_to_the_8_bit_range() {
        let value = [0.0, 0.0, 255.0, 0.0, 0.0];
        let out = patch_normalise(&value, &[1; 5], 5, 1, 5, 4.0);
        assert_eq!(out[2], 255);
        assert_eq!(out[1], 0);
    }

    #[test]
    fn vector_output_row_gives_the_scalar_bytes() {
        let mut rng = crate::rng::Rng::new(5);
        let n = 203;
        let vals: Vec<u16> = (0..n).map(|_| (rng.next_u64() % 65_536) as u16).collect();
        let oks: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.3) as u8).collect();
        let vc: Vec<u32> = (0..n).map(|_| (rng.next_u64() % 442) as u32).collect();
        let vs: Vec<u32> = vc
            .iter()
            .map(|&c| (rng.next_u64() % (c as u64 * 65_535 + 1)) as u32)
            .collect();
        for gamma in [0.5f32, 2.0, 7.3] {
            let mut fast = vec![9u8; n];
            output_row(&vals, &oks, &vs, &vc, gamma, &mut fast);
            let slow: Vec<u8> = (0..n)
                .map(|i| {
                    let mean = vs[i] as f32 / (vc[i].max(1) as f32);
                    let y = ((I0 + gamma * (vals[i] as f32 - mean) * (1.0 / 256.0))
                        .clamp(0.0, 255.0)
                        + 0.5) as u8;
                    if oks[i] != 0 { y } else { 0 }
                })
                .collect();
            assert_eq!(fast, slow, "gamma {gamma}");
        }
    }

    #[test]
    fn running_sums_match_brute_force() {
        let (w, h) = (37, 23);
        let mut rng = crate::rng::Rng::new(9);
        let value: Vec<f32> = (0..w * h).map(|_| rng.range(0.0, 255.0) as f32).collect();
        let valid: Vec<u8> = (0..w * h).map(|_| (rng.uniform() > 0.2) as u8).collect();
        for l in [3, 7, 15] {
            let fast = patch_normalise(&value, &valid, w, h, l, 2.0);
            let slow = brute(&value, &valid, w, h, l, 2.0);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (*a as i32 - *b as i32).abs())
                .max()
                .unwrap();
            assert!(worst <= 1, "l={l}: worst difference {worst}");
        }
    }

    #[test]
    fn row_prefix_sums_are_exact() {
        let mut rng = crate::rng::Rng::new(4);
        for n in [0, 1, 15, 16, 17, 47, 48, 700] {
            let vals: Vec<u16> = (0..n)
                .map(|i| {
                    if i % 5 == 0 {
                        u16::MAX
                    } else {
                        (rng.uniform() * 65535.0) as u16
                    }
                })
                .collect();
            let oks: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.3) as u8).collect();
            let (mut ps, mut pc) = (vec![0u32; n], vec![0u32; n]);
            prefix_row(&vals, &oks, &mut ps, &mut pc);
            let (mut s, mut c) = (0u32, 0u32);
            for i in 0..n {
                s += if oks[i] != 0 { vals[i] as u32 } else { 0 };
                c += oks[i] as u32;
                assert_eq!((ps[i], pc[i]), (s, c), "n={n}, i={i}");
            }
        }
    }

    /// A 64×48 pinhole camera with some distortion, 2 m below the ceiling.
    fn small_camera(vehicle_from_camera: Pose2) -> Camera {
        Camera {
            id: "c".into(),
            intrinsics: Intrinsics::new(
                64,
                48,
                40.0,
                40.0,
                31.5,
                23.5,
                Lens::Pinhole([-0.1, 0.01, 0.0, 0.0, 0.0]),
            ),
            vehicle_from_camera,
            ceiling_distance_m: 2.0,
        }
    }

    #[test]
    fn a_cropped_table_knows_the_image_rows_it_reads() {
        let camera = small_camera(Pose2::new(0.0, 0.0, 0.0));
        // Values encode the image row, so a warped pixel tells which rows it read.
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, v as f32 * 4.0);
            }
        }
        let res = 0.02;
        let full = ProjectionTable::new(&camera, res * 4.0);
        assert_eq!(full.source_rows, [0, 48]);
        let table = full.cropped(1.2, 0.8);
        let [first, end] = table.source_rows;
        assert!(first > 0 && end < 48, "{first}..{end}");
        for heading in [0.0, 0.4, 1.3] {
            let patch = warp_to_mosaic(&image, &table, &Pose2::new(1.0, 2.0, heading), res);
            let mut checked = 0;
            for (&x, &ok) in patch.value.iter().zip(&patch.valid) {
                if ok == 1 {
                    let v = x as f32 / 256.0 / 4.0;
                    assert!(
                        v >= first as f32 && v <= (end - 1) as f32,
                        "{v}: {first}..{end}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 500, "{checked}");
        }
    }

    #[test]
    fn warp_places_pixels_where_the_camera_model_says() {
        let camera = small_camera(Pose2::new(0.3, 0.1, 0.2));
        // An image whose value encodes its column: the warped value must match the
        // column the lens model gives for each mosaic pixel.
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, u as f32 * 2.0);
            }
        }
        let res = 0.02;
        let table = ProjectionTable::new(&camera, res * 4.0);
        let world_from_vehicle = Pose2::new(3.0, -1.0, 0.7);
        let world_from_camera = world_from_vehicle * camera.vehicle_from_camera;
        let patch = warp_to_mosaic(&image, &table, &world_from_camera, res);
        let mut checked = 0;
        for row in 0..patch.rect.height as i64 {
            for col in 0..patch.rect.width as i64 {
                let i = (row * patch.rect.width as i64 + col) as usize;
                let world = pixel_centre_in_world(patch.rect.c0 + col, patch.rect.q0 + row, res);
                let pixel = camera.world_to_pixel(&world_from_vehicle, world);
                let inside = pixel
                    .is_some_and(|p| p[0] >= 0.5 && p[1] >= 0.5 && p[0] <= 62.5 && p[1] <= 46.5);
                if patch.valid[i] == 1 {
                    let p = pixel.expect("valid pixels are imaged");
                    // 8.8 fixed point: one step is 1/256 of a grey level.
                    let got = patch.value[i] as f32 / 256.0;
                    assert!(
                        (got - 2.0 * p[0] as f32).abs() < 0.02,
                        "{got} vs {}",
                        2.0 * p[0]
                    );
                    checked += 1;
                } else {
                    assert!(
                        !inside,
                        "pixel {pixel:?} inside the image but marked invalid"
                    );
                }
            }
        }
        assert!(checked > 500, "{checked}");
    }
}
