//! What the rigid registration cannot see: the affine misfit of two registered frames on
//! the ceiling grid, found by Gauss–Newton image alignment. Where the back is not the
//! plane the mosaic assumes, the apparent motion of a point is the camera's motion
//! scaled by `1 - h/Z` of its depth `Z`, so a ceiling that slopes across the overlap
//! turns the apparent motion (a rotation bias) and one that slopes along it stretches it.
//! From the misfit's linear part this module reads the rotation the relief cannot bias
//! and, along the motion, how much the depth changes ([`super::relief`]).

use super::{DepthStep, FrameMap, REGISTER_PATCH_M};
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::grid::{PixelRect, box_rect};
use crate::imageio::GrayImage;
use crate::params::Params;
use crate::preprocess::{ProjectionTable, prepare_frame};

/// The misfit `d(x) = shift + linear · (x - centre)` (world metres) that takes a point
/// of the registered frame `b` to where frame `a` shows the same ceiling: `b(x) = a(x +
/// d(x))`, with the standard deviations of its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AffineMisfit {
    /// World position the misfit is centred on (the overlap's centroid), metres.
    pub centre: [f64; 2],
    pub shift: [f64; 2],
    /// Row-major: `[[dxx, dxy], [dyx, dyy]]`.
    pub linear: [[f64; 2]; 2],
    /// Standard deviations of `shift` (metres) and of the linear part's entries.
    pub sigma_shift: f64,
    pub sigma_linear: f64,
    /// Pixels the fit used.
    pub pixels: usize,
}

impl AffineMisfit {
    /// The rotation frame `b` needs (radians, anticlockwise), read where a depth
    /// gradient cannot fake one: with `t_world` the motion of `b`'s camera centre from
    /// `a`'s, the relief displaces every point along `t_world` only (by `-t (g·(x -
    /// centre)) / h` for a depth gradient `g`), so the rotation is how the misfit across
    /// the motion varies along it. `None` where the motion is too short to give a
    /// direction.
    pub fn rotation(&self, t_world: [f64; 2]) -> Option<f64> {
        let u = direction(t_world)?;
        Some(self.linear_form([-u[1], u[0]], u))
    }

    /// The misfit's stretch along the motion `t_world` (dimensionless): `-(depth
    /// change) / h` between the two frames' footprints. `None` where the motion is too
    /// short to give a direction.
    pub fn stretch(&self, t_world: [f64; 2]) -> Option<f64> {
        let u = direction(t_world)?;
        Some(self.linear_form(u, u))
    }

    /// `aᵀ · linear · b`: how the misfit's component along `a` varies along `b`.
    fn linear_form(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let l = &self.linear;
        a[0] * (l[0][0] * b[0] + l[0][1] * b[1]) + a[1] * (l[1][0] * b[0] + l[1][1] * b[1])
    }
}

/// The unit vector along `t_world`, `None` for a motion under 5 cm.
fn direction(t_world: [f64; 2]) -> Option<[f64; 2]> {
    let len = t_world[0].hypot(t_world[1]);
    (len >= 0.05).then(|| [t_world[0] / len, t_world[1] / len])
}

/// A frame's pixels on the level's global grid (pixel `(c, q)` centred at world
/// `((c + 0.5) r, -(q + 0.5) r)`).
pub struct GridImage<'a> {
    pub c0: i64,
    pub q0: i64,
    pub width: usize,
    pub height: usize,
    pub value: &'a [f32],
    /// Non-zero where the pixel is seen.
    pub valid: &'a [u8],
}

impl GridImage<'_> {
    /// Bilinear sample and gradient (per pixel) at global pixel coordinates; `None`
    /// unless all four pixels around it are seen.
    #[inline]
    fn sample(&self, c: f64, q: f64) -> Option<(f64, f64, f64)> {
        // Pixel centres at integer + 0.5: the sample between the four around.
        let (fc, fq) = (c - 0.5, q - 0.5);
        let (c0, q0) = (fc.floor(), fq.floor());
        let (ac, aq) = (fc - c0, fq - q0);
        let (x, y) = (c0 as i64 - self.c0, q0 as i64 - self.q0);
        if x < 0 || y < 0 || x as usize + 1 >= self.width || y as usize + 1 >= self.height {
            return None;
        }
        let (w, i) = (self.width, y as usize * self.width + x as usize);
        let seen = self.valid.get(i..i + w + 2)?;
        let value = self.value.get(i..i + w + 2)?;
        if seen[0] == 0 || seen[1] == 0 || seen[w] == 0 || seen[w + 1] == 0 {
            return None;
        }
        let (p00, p10) = (value[0] as f64, value[1] as f64);
        let (p01, p11) = (value[w] as f64, value[w + 1] as f64);
        let top = p00 + ac * (p10 - p00);
        let bottom = p01 + ac * (p11 - p01);
        let value = top + aq * (bottom - top);
        let gc = (p10 - p00) * (1.0 - aq) + (p11 - p01) * aq;
        let gq = bottom - top;
        Some((value, gc, gq))
    }
}

/// The part of a frame's grid that a misfit reads, copied out and [`smoothed`]: the
/// pixels within a box around the camera and the smoothing's reach beyond it, so that
/// every pixel inside the box is smoothed as over the whole frame (a fisheye's frame
/// covers several times the box).
pub(super) struct SmoothedGrid {
    rect: PixelRect,
    value: Vec<f32>,
    valid: Vec<u8>,
}

impl SmoothedGrid {
    /// The pixels of `frame` (values and seen mask over `frame_rect`) within `half_m`
    /// (forward, left) of the camera at `world_from_camera`, smoothed.
    pub(super) fn around(
        frame: (&[u8], &[u8], PixelRect),
        world_from_camera: &Pose2,
        half_m: [f64; 2],
        resolution_m: f64,
    ) -> SmoothedGrid {
        let (value, valid, frame_rect) = frame;
        let reach = 2 * SMOOTHING_PASSES as i64;
        let inner = box_rect(
            [-half_m[0], -half_m[1], half_m[0], half_m[1]],
            world_from_camera,
            resolution_m,
        );
        let grown = PixelRect {
            c0: inner.c0.saturating_sub(reach),
            q0: inner.q0.saturating_sub(reach),
            width: inner.width.saturating_add(2 * reach as u32),
            height: inner.height.saturating_add(2 * reach as u32),
        };
        let mut rect = grown.intersect(&frame_rect);
        // An even offset into the frame, so that the misfit samples the same pixels of
        // the crop as of the whole frame (every [`STRIDE`]th from its corner).
        let odd = |offset: i64| offset.rem_euclid(STRIDE as i64);
        let (dc, dq) = (odd(rect.c0 - frame_rect.c0), odd(rect.q0 - frame_rect.q0));
        if !rect.is_empty() {
            rect.c0 -= dc;
            rect.q0 -= dq;
            rect.width += dc as u32;
            rect.height += dq as u32;
        }
        let (w, h) = (rect.width as usize, rect.height as usize);
        let frame_w = frame_rect.width as usize;
        let (x0, y0) = (
            (rect.c0 - frame_rect.c0) as usize,
            (rect.q0 - frame_rect.q0) as usize,
        );
        let mut crop_value = Vec::with_capacity(w * h);
        let mut crop_valid = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            let start = y * frame_w + x0;
            match (value.get(start..start + w), valid.get(start..start + w)) {
                (Some(v), Some(m)) => {
                    crop_value.extend_from_slice(v);
                    crop_valid.extend_from_slice(m);
                }
                // A frame shorter than its rectangle: nothing of it is seen there.
                _ => {
                    crop_value.resize(crop_value.len() + w, 0);
                    crop_valid.resize(crop_valid.len() + w, 0);
                }
            }
        }
        SmoothedGrid {
            rect,
            value: smoothed(&crop_value, &crop_valid, w, h),
            valid: crop_valid,
        }
    }

    /// The grid with `valid` for its seen mask (this grid's own where `None`).
    fn image<'a>(&'a self, valid: Option<&'a [u8]>) -> GridImage<'a> {
        GridImage {
            c0: self.rect.c0,
            q0: self.rect.q0,
            width: self.rect.width as usize,
            height: self.rect.height as usize,
            value: &self.value,
            valid: valid.unwrap_or(&self.valid),
        }
    }
}

/// `value` smoothed by the binomial kernel `[1 4 6 4 1] / 16` along rows and columns,
/// [`SMOOTHING_PASSES`] times (a Gaussian of two pixels' sigma), each pixel from its
/// seen neighbours only; unseen pixels are 0. Both frames of a misfit are smoothed
/// alike before it is fitted: sampled between pixel centres, bilinear interpolation
/// averages the sensor's noise, so the raw images' misfit is lowest where the samples
/// fall between pixels, a turn of a fraction of a milliradian away from the truth, to
/// either side. The smoothing leaves the interpolation little noise to average.
pub fn smoothed(value: &[u8], valid: &[u8], width: usize, height: usize) -> Vec<f32> {
    let n = width * height;
    if value.len() < n || valid.len() < n {
        return vec![0.0; value.len()];
    }
    // The kernel over value × seen and over seen, then their ratio: each pass is the
    // same 5-tap sum, along rows and then along columns.
    let mut weighted: Vec<f32> = value[..n]
        .iter()
        .zip(&valid[..n])
        .map(|(&v, &m)| if m != 0 { v as f32 } else { 0.0 })
        .collect();
    let mut seen: Vec<f32> = valid[..n].iter().map(|&m| (m != 0) as u8 as f32).collect();
    let mut scratch = vec![0f32; n];
    for layer in [&mut weighted, &mut seen] {
        for _ in 0..SMOOTHING_PASSES {
            for (row, out) in layer
                .chunks_exact(width)
                .zip(scratch.chunks_exact_mut(width))
            {
                binomial_row(row, out);
            }
            // Down the columns, a row at a time: each output row the kernel's sum of the
            // five input rows around it.
            layer.fill(0.0);
            for y in 0..height {
                let out = &mut layer[y * width..(y + 1) * width];
                for (j, k) in BINOMIAL.iter().enumerate() {
                    let source = y as i64 + j as i64 - 2;
                    if source < 0 || source >= height as i64 {
                        continue;
                    }
                    let start = source as usize * width;
                    for (o, v) in out.iter_mut().zip(&scratch[start..start + width]) {
                        *o += k * v;
                    }
                }
            }
        }
    }
    weighted
        .iter()
        .zip(&seen)
        .zip(&valid[..n])
        .map(|((&s, &w), &m)| if m != 0 && w > 0.0 { s / w } else { 0.0 })
        .collect()
}

/// How many times [`smoothed`] applies the [`BINOMIAL`] kernel: a Gaussian of two
/// pixels' sigma. On the photograph surveys one pass does as well; on the procedural
/// ceiling, whose detail is coarser, the poses kept improving to about two pixels (its
/// 40 m seed 1 survey 6.8, 5.7, 5.4 and 5.2 mm RMS with 1, 2, 3 and 4 passes, and 4.9
/// with 8, at twice the cost).
pub const SMOOTHING_PASSES: usize = 4;

/// The binomial kernel `[1 4 6 4 1] / 16`.
const BINOMIAL: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// `out[i] = Σ k_j row[i + j - 2]` with the [`BINOMIAL`] kernel, samples off the row
/// counting 0.
fn binomial_row(row: &[f32], out: &mut [f32]) {
    let len = row.len();
    for (i, o) in out.iter_mut().enumerate().take(len) {
        *o = if i >= 2 && i + 2 < len {
            BINOMIAL[0] * row[i - 2]
                + BINOMIAL[1] * row[i - 1]
                + BINOMIAL[2] * row[i]
                + BINOMIAL[3] * row[i + 1]
                + BINOMIAL[4] * row[i + 2]
        } else {
            BINOMIAL
                .iter()
                .enumerate()
                .filter_map(|(j, k)| Some(k * row.get((i + j).checked_sub(2)?)?))
                .sum()
        };
    }
}

/// Samples every this many pixels in each direction: neighbouring pixels of the grid
/// share most of a camera pixel, so denser sampling adds time, not information.
const STRIDE: usize = 2;
/// How many grid pixels a camera pixel's blur correlates, for honest sigmas.
const CORRELATED_SAMPLES: f64 = 4.0;

/// The affine misfit of `b` against `a` (both on one grid of `resolution_m`), by
/// Gauss–Newton from zero, with a Huber weight on the intensity residuals. `None` where
/// too little overlaps or the fit is singular.
pub fn affine_misfit(a: &GridImage, b: &GridImage, resolution_m: f64) -> Option<AffineMisfit> {
    // The samples of b that a sees, in global pixel coordinates.
    let mut samples: Vec<(f64, f64, f64)> = Vec::new();
    for y in (STRIDE / 2..b.height).step_by(STRIDE) {
        for x in (STRIDE / 2..b.width).step_by(STRIDE) {
            let i = y * b.width + x;
            if b.valid.get(i).copied().unwrap_or(0) == 0 {
                continue;
            }
            let (c, q) = (
                (b.c0 + x as i64) as f64 + 0.5,
                (b.q0 + y as i64) as f64 + 0.5,
            );
            if a.sample(c, q).is_some() {
                samples.push((c, q, b.value.get(i).copied().unwrap_or(0.0) as f64));
            }
        }
    }
    if samples.len() < 2000 {
        return None;
    }
    let n = samples.len() as f64;
    let (mc, mq) = samples
        .iter()
        .fold((0.0, 0.0), |s, p| (s.0 + p.0 / n, s.1 + p.1 / n));
    // Parameters in pixels: shift (c, q), linear [[cc, cq], [qc, qq]].
    let mut p = [0.0f64; 6];
    let mut huber = f64::INFINITY;
    let mut last = None;
    for iteration in 0..8 {
        // The normal equations' lower triangle, row by row, and right-hand side.
        let mut lower = [0.0f64; 21];
        let mut g = [0.0f64; 6];
        let mut abs_residuals = Vec::with_capacity(if iteration == 0 { samples.len() } else { 0 });
        let (mut sum_sq, mut used) = (0.0, 0usize);
        for &(c, q, target) in &samples {
            let (dc, dq) = (c - mc, q - mq);
            let wc = c + p[0] + p[2] * dc + p[3] * dq;
            let wq = q + p[1] + p[4] * dc + p[5] * dq;
            let Some((value, gc, gq)) = a.sample(wc, wq) else {
                continue;
            };
            let e = value - target;
            if iteration == 0 {
                abs_residuals.push(e.abs());
            }
            let w = if e.abs() <= huber {
                1.0
            } else {
                huber / e.abs()
            };
            let j = [gc, gq, gc * dc, gc * dq, gq * dc, gq * dq];
            let mut k = 0;
            for (row, &jr) in j.iter().enumerate() {
                let wj = w * jr;
                for &jc in &j[..=row] {
                    lower[k] += wj * jc;
                    k += 1;
                }
                g[row] += w * e * jr;
            }
            sum_sq += w * e * e;
            used += 1;
        }
        if used < 2000 {
            return None;
        }
        if iteration == 0 {
            let mid = abs_residuals.len() / 2;
            let (_, median, _) = abs_residuals.select_nth_unstable_by(mid, f64::total_cmp);
            huber = (1.5 * 1.4826 * *median).max(1.0);
        }
        let mut h = nalgebra::Matrix6::<f64>::zeros();
        let mut k = 0;
        for row in 0..6 {
            for col in 0..=row {
                h[(row, col)] = lower[k];
                k += 1;
            }
        }
        h.fill_upper_triangle_with_lower_triangle();
        let cholesky = h.cholesky()?;
        let step = cholesky.solve(&nalgebra::Vector6::from(g));
        for (k, s) in step.iter().enumerate() {
            p[k] -= s;
        }
        let variance = sum_sq / (used as f64 - 6.0).max(1.0) * CORRELATED_SAMPLES;
        last = Some((cholesky.inverse() * variance, used));
        if step.iter().take(2).all(|s| s.abs() < 1e-3)
            && step.iter().skip(2).all(|s| s.abs() < 1e-5)
        {
            break;
        }
    }
    let (covariance, used) = last?;
    // Grid pixels to world metres: x = r (c + 0.5), y = -r (q + 0.5), so shifts scale by
    // (r, -r) and the linear part's off-diagonal entries change sign.
    let r = resolution_m;
    let sigma_shift = ((covariance[(0, 0)] + covariance[(1, 1)]) / 2.0).sqrt() * r;
    let sigma_linear =
        ((covariance[(2, 2)] + covariance[(3, 3)] + covariance[(4, 4)] + covariance[(5, 5)]) / 4.0)
            .sqrt();
    Some(AffineMisfit {
        centre: [r * mc, -r * mq],
        shift: [r * p[0], -r * p[1]],
        linear: [[p[2], -p[3]], [-p[4], p[5]]],
        sigma_shift,
        sigma_linear,
        pixels: used,
    })
}

/// The part of a frame the misfit that turns a registration is fitted over, as a
/// multiple of [`REGISTER_PATCH_M`] (6 m × 4.5 m): all of a pinhole's footprint on a
/// ceiling 2.5 m away, and not a fisheye's far field, where the ceiling is resolved
/// coarsely and the projection's interpolation errors move with the camera.
pub const AFFINE_PATCH_SCALE: f64 = 1.5;

/// The part of a frame the misfit that gives a registration's depth step is fitted
/// over, as a multiple of [`REGISTER_PATCH_M`]: the rigid fit's own patch, since the
/// depth that scales the motion the rigid fit measured is the depth over the pixels it
/// matched. (Over the rotation's wider patch, the steps left the 8 photograph surveys'
/// poses about a millimetre RMS further from the truth on average.)
pub const DEPTH_PATCH_SCALE: f64 = 1.0;

/// What the affine misfits add to a rigid registration.
pub(super) struct Correction {
    /// The vehicle's pose turned by the rotation a depth gradient cannot fake, and the
    /// turn's standard deviation (radians), with `register.affine`.
    pub turned: Option<(Pose2, f64)>,
    /// The change of the ceiling's depth from the map's footprint to the frame's (with
    /// `register.relief`).
    pub depth_step: Option<DepthStep>,
}

/// `image` (the registered frame, at `world_from_vehicle`) warped again and aligned
/// with the map's frame by affine misfits: each part `None` where it is not switched on
/// or its misfit cannot be fitted (too little overlap, a singular fit, no motion).
pub(super) fn correct(
    map: &FrameMap,
    image: &GrayImage,
    camera: &Camera,
    table: &ProjectionTable,
    world_from_vehicle: &Pose2,
    params: &Params,
) -> Correction {
    let (turn, relief) = (params.register.affine, params.register.relief);
    if !(turn || relief) {
        return Correction {
            turned: None,
            depth_step: None,
        };
    }
    let r = params.mosaic.resolution_m;
    let world_from_camera = *world_from_vehicle * camera.vehicle_from_camera;
    let b = prepare_frame(
        image,
        table,
        &world_from_camera,
        r,
        params.mosaic.l_patch,
        params.mosaic.gamma_r,
        None,
    );
    let camera_from_world = world_from_camera.inverse().transformer();
    // The map's frame is smoothed once over twice the widest patch around its camera,
    // which holds the patch of any frame that overlaps it by much.
    let widest = AFFINE_PATCH_SCALE.max(DEPTH_PATCH_SCALE);
    let half_m = |scale: f64| REGISTER_PATCH_M.map(|m| scale * m / 2.0);
    let layers = &map.level.layers;
    let smoothed_a = map.smoothed.get_or_init(|| {
        SmoothedGrid::around(
            (
                &layers.m,
                &layers.v,
                PixelRect {
                    c0: map.level.c0,
                    q0: map.level.q0,
                    width: layers.width,
                    height: layers.height,
                },
            ),
            &map.world_from_camera,
            half_m(2.0 * widest),
            r,
        )
    });
    let smoothed_b = SmoothedGrid::around(
        (&b.value, &b.valid, b.rect),
        &world_from_camera,
        half_m(widest),
        r,
    );
    let grid_a = smoothed_a.image(None);
    let t_world = [
        world_from_camera.x - map.world_from_camera.x,
        world_from_camera.y - map.world_from_camera.y,
    ];
    // The misfit over the central `scale` of the registered patch.
    let misfit_over = |scale: f64| {
        let half = half_m(scale);
        let rect = smoothed_b.rect;
        let w = (rect.width as usize).max(1);
        let valid: Vec<u8> = smoothed_b
            .valid
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let (col, row) = ((i % w) as i64 + rect.c0, (i / w) as i64 + rect.q0);
                let point_in_world = [(col as f64 + 0.5) * r, -(row as f64 + 0.5) * r];
                let [forward, left] = camera_from_world(point_in_world);
                if forward.abs() > half[0] || left.abs() > half[1] {
                    0
                } else {
                    v
                }
            })
            .collect();
        affine_misfit(&grid_a, &smoothed_b.image(Some(&valid)), r)
    };
    let h = camera.ceiling_distance_m;
    let depth_step = relief
        .then(|| misfit_over(DEPTH_PATCH_SCALE))
        .flatten()
        .and_then(|misfit| {
            Some(DepthStep {
                metres: -h * misfit.stretch(t_world)?,
                sigma_m: h * misfit.sigma_linear,
            })
        });
    let turned = turn
        .then(|| misfit_over(AFFINE_PATCH_SCALE))
        .flatten()
        .and_then(|misfit| {
            let rotation = misfit.rotation(t_world)?;
            // The camera turned about the misfit's centre by the rotation. The
            // misfit's shift is left to the rigid fit: over the wider patch it carries
            // more of what the plane model does not hold (the relief's depth where the
            // patches differ, the lamp's shading of the relief, which moves with the
            // vehicle).
            let (dx, dy) = (
                world_from_camera.x - misfit.centre[0],
                world_from_camera.y - misfit.centre[1],
            );
            let moved = Pose2::new(
                world_from_camera.x - rotation * dy,
                world_from_camera.y + rotation * dx,
                world_from_camera.theta + rotation,
            );
            Some((
                moved * camera.vehicle_from_camera.inverse(),
                misfit.sigma_linear,
            ))
        });
    Correction { turned, depth_step }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture on the grid, sampled at arbitrary points.
    fn texture(c: f64, q: f64) -> f64 {
        let mut v = 128.0;
        for (k, (fx, fy, ph)) in [
            (0.31, 0.17, 0.3),
            (0.13, -0.29, 1.1),
            (-0.21, 0.23, 2.0),
            (0.07, 0.11, 0.7),
            (0.41, 0.05, 2.9),
        ]
        .iter()
        .enumerate()
        {
            v += (30.0 - 4.0 * k as f64) * (fx * c + fy * q + ph).sin();
        }
        v.clamp(0.0, 255.0)
    }

    fn grid(
        c0: i64,
        q0: i64,
        w: usize,
        h: usize,
        warp: impl Fn(f64, f64) -> (f64, f64),
    ) -> (Vec<f32>, Vec<u8>) {
        let mut value = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (c, q) = ((c0 + x as i64) as f64 + 0.5, (q0 + y as i64) as f64 + 0.5);
                let (sc, sq) = warp(c, q);
                value[y * w + x] = texture(sc, sq).round() as f32;
            }
        }
        (value, vec![1u8; w * h])
    }

    #[test]
    fn a_known_affine_misfit_is_recovered() {
        let r = 0.01;
        let (va, ma) = grid(0, 0, 300, 240, |c, q| (c, q));
        // b(x) = a(x + d(x)) with d = shift + linear (x - centre), in pixels.
        let (shift, lin) = ([0.4, -0.3], [[0.002, -0.003], [0.001, -0.0015]]);
        let (centre_c, centre_q) = (150.5, 120.5);
        let (vb, mb) = grid(40, 30, 220, 180, |c, q| {
            let (dc, dq) = (c - centre_c, q - centre_q);
            (
                c + shift[0] + lin[0][0] * dc + lin[0][1] * dq,
                q + shift[1] + lin[1][0] * dc + lin[1][1] * dq,
            )
        });
        let a = GridImage {
            c0: 0,
            q0: 0,
            width: 300,
            height: 240,
            value: &va,
            valid: &ma,
        };
        let b = GridImage {
            c0: 40,
            q0: 30,
            width: 220,
            height: 180,
            value: &vb,
            valid: &mb,
        };
        let fit = affine_misfit(&a, &b, r).unwrap();
        // The centroid of b's samples is its centre (150, 120) in pixels.
        assert!((fit.centre[0] - 1.5).abs() < 0.01 && (fit.centre[1] + 1.2).abs() < 0.01);
        assert!(
            (fit.shift[0] - shift[0] * r).abs() < 2e-5,
            "{:?}",
            fit.shift
        );
        assert!(
            (fit.shift[1] + shift[1] * r).abs() < 2e-5,
            "{:?}",
            fit.shift
        );
        let expected = [[lin[0][0], -lin[0][1]], [-lin[1][0], lin[1][1]]];
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (fit.linear[i][j] - expected[i][j]).abs() < 1e-4,
                    "{:?} against {expected:?}",
                    fit.linear
                );
            }
        }
    }

    #[test]
    fn the_smoothing_is_a_binomial_over_the_seen_pixels_only() {
        let (w, h) = (21usize, 19usize);
        // A spike in a flat field spreads as the kernel's passes compounded: [1 4 6 4 1]
        // applied n times is the binomial of order 4n, C(4n, k) / 2^(4n).
        let mut value = vec![100u8; w * h];
        value[9 * w + 10] = 116;
        let valid = vec![1u8; w * h];
        let out = smoothed(&value, &valid, w, h);
        let order = 4 * SMOOTHING_PASSES as i64;
        let binomial = |k: i64| -> f64 {
            if k < 0 || k > order {
                return 0.0;
            }
            (0..k).fold(1.0, |c, i| c * (order - i) as f64 / (i + 1) as f64)
                / 2f64.powi(order as i32)
        };
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as i64 - 10, y as i64 - 9);
                let expected = 100.0 + 16.0 * binomial(dx + order / 2) * binomial(dy + order / 2);
                assert!(
                    (out[y * w + x] as f64 - expected).abs() < 1e-3,
                    "({x}, {y}): {} against {expected}",
                    out[y * w + x]
                );
            }
        }
        // Unseen pixels neither count nor get a value: a seen field of 50 beside an
        // unseen one of 250 stays 50.
        let value: Vec<u8> = (0..w * h)
            .map(|i| if i % w < 4 { 50 } else { 250 })
            .collect();
        let valid: Vec<u8> = (0..w * h).map(|i| (i % w < 4) as u8).collect();
        let out = smoothed(&value, &valid, w, h);
        for (i, v) in out.iter().enumerate() {
            let expected = if i % w < 4 { 50.0 } else { 0.0 };
            assert!((v - expected).abs() < 1e-4, "pixel {i}: {v}");
        }
    }

    #[test]
    fn a_crop_around_the_camera_is_smoothed_as_the_whole_frame_inside_its_box() {
        // A frame of 300 × 240 grid pixels at 1 cm, a corner of it unseen, and a camera
        // turned 0.4 rad inside it.
        let frame_rect = PixelRect {
            c0: -137,
            q0: 51,
            width: 300,
            height: 240,
        };
        let (w, h) = (300usize, 240usize);
        let value: Vec<u8> = (0..w * h)
            .map(|i| (texture((i % w) as f64, (i / w) as f64) * 0.5 + 128.0) as u8)
            .collect();
        let valid: Vec<u8> = (0..w * h)
            .map(|i| !(i % w < 40 && i / w < 30) as u8)
            .collect();
        let whole = smoothed(&value, &valid, w, h);
        let r = 0.01;
        let world_from_camera = Pose2::new(0.1, -1.8, 0.4);
        let half_m = [0.6, 0.45];
        let crop =
            SmoothedGrid::around((&value, &valid, frame_rect), &world_from_camera, half_m, r);
        assert!(crop.rect.width < frame_rect.width && crop.rect.height < frame_rect.height);
        // The misfit's samples fall on the same pixels of the crop as of the frame.
        assert_eq!((crop.rect.c0 - frame_rect.c0) % STRIDE as i64, 0);
        assert_eq!((crop.rect.q0 - frame_rect.q0) % STRIDE as i64, 0);
        let camera_from_world = world_from_camera.inverse();
        let mut inside = 0;
        for y in 0..h {
            for x in 0..w {
                let (c, q) = (frame_rect.c0 + x as i64, frame_rect.q0 + y as i64);
                let [forward, left] =
                    camera_from_world.transform([(c as f64 + 0.5) * r, -(q as f64 + 0.5) * r]);
                if forward.abs() > half_m[0] || left.abs() > half_m[1] {
                    continue;
                }
                let (cx, cy) = ((c - crop.rect.c0) as usize, (q - crop.rect.q0) as usize);
                let i = cy * crop.rect.width as usize + cx;
                assert_eq!(crop.value[i], whole[y * w + x], "pixel ({c}, {q})");
                assert_eq!(crop.valid[i], valid[y * w + x]);
                inside += 1;
            }
        }
        assert!(inside > 8000, "{inside} pixels inside the box");
    }

    /// A misfit with only a linear part, centred on the origin.
    fn linear_only(linear: [[f64; 2]; 2]) -> AffineMisfit {
        AffineMisfit {
            centre: [0.0, 0.0],
            shift: [0.0, 0.0],
            linear,
            sigma_shift: 0.0,
            sigma_linear: 0.0,
            pixels: 0,
        }
    }

    #[test]
    fn a_depth_gradient_does_not_rotate() {
        // Motion t along world x, a ceiling 2.5 m away rising 1 cm a metre along x and
        // 2 cm a metre across: d = -t (g·x) / h plus a true rotation of 1 mrad.
        let (t, h, g, rot) = (0.5, 2.5, [0.01, 0.02], 0.001);
        let misfit = linear_only([[-t * g[0] / h, -t * g[1] / h - rot], [rot, 0.0]]);
        assert!((misfit.rotation([t, 0.0]).unwrap() - rot).abs() < 1e-12);
        // The antisymmetric part, which a rigid fit reads, is biased by t g_y / (2 h).
        let antisymmetric = (misfit.linear[1][0] - misfit.linear[0][1]) / 2.0;
        assert!((antisymmetric - rot - t * g[1] / (2.0 * h)).abs() < 1e-12);
        // The same seen driving along y.
        let misfit = linear_only([[0.0, -rot], [rot - t * g[0] / h, -t * g[1] / h]]);
        assert!((misfit.rotation([0.0, t]).unwrap() - rot).abs() < 1e-12);
        assert!(misfit.rotation([0.01, 0.0]).is_none());
    }

    #[test]
    fn the_stretch_along_the_motion_is_the_depth_change() {
        // As above: over the motion t the ceiling gets deeper by t g_x driving along x,
        // by t g_y driving along y, and the stretch is minus that over h.
        let (t, h, g, rot) = (0.5, 2.5, [0.01, 0.02], 0.001);
        let along_x = linear_only([[-t * g[0] / h, -t * g[1] / h - rot], [rot, 0.0]]);
        let step = -h * along_x.stretch([t, 0.0]).unwrap();
        assert!((step - t * g[0]).abs() < 1e-12, "{step}");
        let along_y = linear_only([[0.0, -rot], [rot - t * g[0] / h, -t * g[1] / h]]);
        let step = -h * along_y.stretch([0.0, t]).unwrap();
        assert!((step - t * g[1]).abs() < 1e-12, "{step}");
        // Driving back along -y, the ceiling gets shallower by t g_y.
        let back = linear_only([[0.0, -rot], [rot + t * g[0] / h, t * g[1] / h]]);
        let step = -h * back.stretch([0.0, -t]).unwrap();
        assert!((step + t * g[1]).abs() < 1e-12, "{step}");
        assert!(along_x.stretch([0.0, 0.01]).is_none());
    }
}
