//! A reference frame on the ceiling grid, ready to be aligned with others: warped once
//! at its guessed pose over a crop around its camera, smoothed, made into a pyramid,
//! and on each level its template, the pixels of strongest gradient in each cell.

use super::LEVELS;
use crate::geometry::Pose2;
use crate::grid::{PixelRect, box_rect};
use crate::preprocess::PreparedFrame;
use crate::register::affine::smoothed_by;

/// Template pixels kept on each level (finest first), those of strongest gradient.
const BUDGET: [usize; LEVELS] = [12_000, 3_000, 1_500, 800];
/// The template's pixels are chosen in squares of this many pixels, each its share.
const CELL_PX: usize = 8;
/// No pixel of less gradient (grey levels over two pixels, L1) is chosen: on a plain
/// part of the ceiling there is only the sensor's noise to align.
const MIN_GRADIENT: f32 = 1.0;
/// The frame's grid kept around its camera, as a multiple of the registered patch
/// (forward, left): the part of another frame's patch this frame can see when the two
/// are a metre apart.
const CROP_SCALE: [f64; 2] = [1.5, 1.25];

/// One level of a frame's pyramid on the grid: pixel `(c, q)` is centred at world
/// `((c + 0.5) r, -(q + 0.5) r)`.
pub(super) struct Level {
    pub(super) r: f64,
    pub(super) c0: i64,
    pub(super) q0: i64,
    pub(super) width: usize,
    pub(super) height: usize,
    /// The grey level where seen, NaN elsewhere: a bilinear sample is NaN exactly where
    /// one of its four pixels is not seen, so the sample says itself whether it is
    /// defined. Nothing else reads an unseen pixel's value.
    pub(super) value: Vec<f32>,
    pub(super) valid: Vec<u8>,
}

impl Level {
    /// The level of grey levels `value` where `valid` is non-zero (the others are
    /// made NaN).
    pub(super) fn new(r: f64, rect: PixelRect, mut value: Vec<f32>, valid: Vec<u8>) -> Level {
        let (width, height) = (rect.width as usize, rect.height as usize);
        crate::cpu::compiled_for_vectors(
            #[inline(always)]
            || {
                for (v, &m) in value.iter_mut().zip(&valid) {
                    *v = if m == 0 { f32::NAN } else { *v };
                }
            },
        );
        Level {
            r,
            c0: rect.c0,
            q0: rect.q0,
            width,
            height,
            value,
            valid,
        }
    }

    /// The bilinear sample at continuous pixel coordinates (pixel centres at integers).
    #[inline]
    pub(super) fn sample(&self, fc: f64, fq: f64) -> Option<f32> {
        // Also refuses NaN.
        if !(fc >= 0.0 && fq >= 0.0) {
            return None;
        }
        let (ic, iq) = (fc as usize, fq as usize);
        if ic + 1 >= self.width || iq + 1 >= self.height {
            return None;
        }
        let (w, i) = (self.width, iq * self.width + ic);
        let (ac, aq) = ((fc - ic as f64) as f32, (fq - iq as f64) as f32);
        let v = &self.value;
        let top = v[i] + ac * (v[i + 1] - v[i]);
        let bottom = v[i + w] + ac * (v[i + w + 1] - v[i + w]);
        let s = top + aq * (bottom - top);
        (!s.is_nan()).then_some(s)
    }

    /// The level above: 2 × 2 blocks averaged where all four are seen, smoothed once.
    fn halved(&self) -> Level {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut value = vec![0f32; w * h];
        let mut valid = vec![0u8; w * h];
        for y in 0..h {
            let (top, bottom) = (2 * y * self.width, (2 * y + 1) * self.width);
            let (vt, vb) = (
                &self.value[top..top + 2 * w],
                &self.value[bottom..bottom + 2 * w],
            );
            let (mt, mb) = (
                &self.valid[top..top + 2 * w],
                &self.valid[bottom..bottom + 2 * w],
            );
            let out = &mut value[y * w..(y + 1) * w];
            let seen = &mut valid[y * w..(y + 1) * w];
            for (((o, m), (a, b)), (ma, mb)) in out
                .iter_mut()
                .zip(seen.iter_mut())
                .zip(vt.chunks_exact(2).zip(vb.chunks_exact(2)))
                .zip(mt.chunks_exact(2).zip(mb.chunks_exact(2)))
            {
                let all = (ma[0] != 0) & (ma[1] != 0) & (mb[0] != 0) & (mb[1] != 0);
                *o = if all {
                    0.25 * (a[0] + a[1] + b[0] + b[1])
                } else {
                    0.0
                };
                *m = all as u8;
            }
        }
        // Smoothed, or the coarser levels alias the ceiling's detail and Gauss–Newton
        // wanders there.
        let value = smoothed_by(&value, &valid, w, h, 1);
        let rect = PixelRect {
            c0: self.c0.div_euclid(2),
            q0: self.q0.div_euclid(2),
            width: w as u32,
            height: h as u32,
        };
        Level::new(2.0 * self.r, rect, value, valid)
    }

    /// Continuous pixel coordinates of the world point `pivot + (x, y)`: `c = x s +
    /// off.0`, `q = -y s + off.1` with `s = 1 / r`.
    pub(super) fn offsets(&self, pivot: [f64; 2]) -> (f64, f64, f64) {
        let s = 1.0 / self.r;
        (
            s,
            pivot[0] * s - 0.5 - self.c0 as f64,
            -pivot[1] * s - 0.5 - self.q0 as f64,
        )
    }
}

/// A frame's pixels chosen for the template on one level: positions relative to the
/// frame's camera (world axes, metres), values and world gradients (per metre).
#[derive(Default)]
pub(super) struct Template {
    pub(super) x: Vec<f32>,
    pub(super) y: Vec<f32>,
    pub(super) t: Vec<f32>,
    pub(super) gx: Vec<f32>,
    pub(super) gy: Vec<f32>,
}

/// One frame on the ceiling grid, ready to be aligned with others: its pyramid, and the
/// template pixels of each level. The grid's "world" is whatever frame the camera's
/// pose is given in (the registration's is the frame's own vehicle's).
pub struct FrameGrids {
    pub world_from_camera: Pose2,
    pub(super) levels: Vec<Level>,
    pub(super) templates: Vec<Template>,
}

impl FrameGrids {
    /// The grids of a frame `prepared` (preprocessed as for the mosaic, at the grid's
    /// resolution `r`) with its camera at `world_from_camera`; the template is the
    /// central `patch_m` (forward, left) around the camera.
    pub fn new(
        prepared: &PreparedFrame,
        world_from_camera: Pose2,
        r: f64,
        patch_m: [f64; 2],
    ) -> FrameGrids {
        let rect = crop_rect(&world_from_camera, r, patch_m);
        let (w, h) = (rect.width as usize, rect.height as usize);
        let mut value = vec![0f32; w * h];
        let mut valid = vec![0u8; w * h];
        let from = prepared.rect;
        let overlap = rect.intersect(&from);
        let (fw, ow) = (from.width as usize, overlap.width as usize);
        for q in overlap.q0..overlap.q0 + overlap.height as i64 {
            let i = ((q - from.q0) as usize) * fw + (overlap.c0 - from.c0) as usize;
            let j = ((q - rect.q0) as usize) * w + (overlap.c0 - rect.c0) as usize;
            let (Some(source), Some(seen)) =
                (prepared.value.get(i..i + ow), prepared.valid.get(i..i + ow))
            else {
                continue;
            };
            // Each pixel of the crop is written once, so the unseen ones keep their 0.
            crate::cpu::compiled_for_vectors(
                #[inline(always)]
                || {
                    for ((v, m), (&s, &seen)) in value[j..j + ow]
                        .iter_mut()
                        .zip(&mut valid[j..j + ow])
                        .zip(source.iter().zip(seen))
                    {
                        *v = if seen != 0 { s as f32 } else { 0.0 };
                        *m = (seen != 0) as u8;
                    }
                },
            );
        }
        let value = smoothed_by(&value, &valid, w, h, 1);
        let mut levels = vec![Level::new(r, rect, value, valid)];
        for _ in 1..LEVELS {
            let next = levels[levels.len() - 1].halved();
            levels.push(next);
        }
        let templates: Vec<Template> = levels
            .iter()
            .zip(BUDGET)
            .map(|(level, budget)| template_of(level, &world_from_camera, patch_m, budget))
            .collect();
        FrameGrids {
            world_from_camera,
            levels,
            templates,
        }
    }

    pub(super) fn pivot(&self) -> [f64; 2] {
        [self.world_from_camera.x, self.world_from_camera.y]
    }
}

/// The grid a frame is kept on around its camera at `world_from_camera`: the
/// [`CROP_SCALE`] of the registered patch `patch_m`, its corners on multiples of
/// `2^(LEVELS - 1)` so that every level's pixels are the blocks of the one below.
pub fn crop_rect(world_from_camera: &Pose2, r: f64, patch_m: [f64; 2]) -> PixelRect {
    let half = crop_half_m(patch_m);
    let inner = box_rect([-half[0], -half[1], half[0], half[1]], world_from_camera, r);
    let step = 1i64 << (LEVELS - 1);
    let c0 = inner.c0.div_euclid(step) * step;
    let q0 = inner.q0.div_euclid(step) * step;
    let round_up = |n: i64| (n + step - 1).div_euclid(step) * step;
    PixelRect {
        c0,
        q0,
        width: round_up(inner.c0 + inner.width as i64 - c0).clamp(0, 1 << 14) as u32,
        height: round_up(inner.q0 + inner.height as i64 - q0).clamp(0, 1 << 14) as u32,
    }
}

/// The half-sizes (forward, left) of the crop kept of a frame registered over `patch_m`.
pub fn crop_half_m(patch_m: [f64; 2]) -> [f64; 2] {
    [
        CROP_SCALE[0] * patch_m[0] / 2.0,
        CROP_SCALE[1] * patch_m[1] / 2.0,
    ]
}

/// About `budget` pixels of strongest gradient (L1, in grey levels per two pixels)
/// within `patch_m` of the camera, an equal share from each [`CELL_PX`] square of the
/// grid that has any.
fn template_of(
    level: &Level,
    world_from_camera: &Pose2,
    patch_m: [f64; 2],
    budget: usize,
) -> Template {
    crate::cpu::compiled_for_vectors(
        #[inline(always)]
        || template_of_impl(level, world_from_camera, patch_m, budget),
    )
}

/// [`template_of`], inlined into the vector build.
#[inline(always)]
fn template_of_impl(
    level: &Level,
    world_from_camera: &Pose2,
    patch_m: [f64; 2],
    budget: usize,
) -> Template {
    let (w, h, r) = (level.width, level.height, level.r);
    let (cx, cy) = (world_from_camera.x, world_from_camera.y);
    let (sin, cos) = world_from_camera.theta.sin_cos();
    let half = patch_m.map(|m| m / 2.0);
    // Each row's pixels inside the turned patch: `forward = cos dx + sin dy` and `left
    // = -sin dx + cos dy` within the half-sizes, solved for the column.
    let columns = |y: usize| -> std::ops::Range<usize> {
        let dy = -((level.q0 + y as i64) as f64 * r + 0.5 * r) - cy;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (k, offset, limit) in [(cos, sin * dy, half[0]), (-sin, cos * dy, half[1])] {
            if k.abs() < 1e-12 {
                if offset.abs() > limit {
                    return 0..0;
                }
                continue;
            }
            let (a, b) = ((-limit - offset) / k, (limit - offset) / k);
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
        // dx = (c0 + x + 0.5) r - cx.
        let to_x = |dx: f64| (dx + cx) / r - 0.5 - level.c0 as f64;
        let (x0, x1) = (to_x(lo).ceil(), to_x(hi).floor());
        // Also refuses NaN.
        if x0
            .partial_cmp(&x1)
            .is_none_or(|o| o == std::cmp::Ordering::Greater)
        {
            return 0..0;
        }
        let x0 = x0.clamp(1.0, w.saturating_sub(1) as f64) as usize;
        let x1 = (x1 + 1.0).clamp(1.0, w.saturating_sub(1) as f64) as usize;
        x0..x1.max(x0)
    };
    let rows = 1..h.saturating_sub(1);
    let (v, value) = (&level.valid, &level.value);
    // Each pixel's gradient (L1) inside the patch where it and its four neighbours are
    // seen, -1 elsewhere: row by row over shifted slices, which the compiler vectorises.
    let mut gradient = vec![-1f32; w * h];
    for y in rows.clone() {
        let xs = columns(y);
        if xs.is_empty() {
            continue;
        }
        let (i0, i1) = (y * w + xs.start, y * w + xs.end);
        let out = &mut gradient[i0..i1];
        let seen = v[i0..i1]
            .iter()
            .zip(&v[i0 - 1..i1 - 1])
            .zip(&v[i0 + 1..i1 + 1])
            .zip(v[i0 - w..i1 - w].iter().zip(&v[i0 + w..i1 + w]));
        let grad = value[i0 + 1..i1 + 1]
            .iter()
            .zip(&value[i0 - 1..i1 - 1])
            .zip(value[i0 + w..i1 + w].iter().zip(&value[i0 - w..i1 - w]));
        for ((o, (((c, l), r), (u, d))), ((right, left), (down, up))) in
            out.iter_mut().zip(seen).zip(grad)
        {
            let all = (*c != 0) & (*l != 0) & (*r != 0) & (*u != 0) & (*d != 0);
            let g = (right - left).abs() + (down - up).abs();
            *o = if all && g >= MIN_GRADIENT { g } else { -1.0 };
        }
    }
    // The strongest pixels of each cell of the grid, so that no one structure (a
    // hanging cable's edges, a bright plate) takes the whole budget: each cell's
    // candidates in row-major order, its quota of the strongest marked.
    let cells_x = w.div_ceil(CELL_PX);
    let cells_y = h.div_ceil(CELL_PX);
    // Outside the patch every gradient is -1, so whole rows and cells are read.
    let mut counts = vec![0u32; cells_x * cells_y];
    for (y, row) in gradient.chunks_exact(w.max(1)).enumerate() {
        let cells = &mut counts[(y / CELL_PX) * cells_x..(y / CELL_PX + 1) * cells_x];
        for (c, part) in cells.iter_mut().zip(row.chunks(CELL_PX)) {
            *c += part.iter().filter(|&&g| g >= 0.0).count() as u32;
        }
    }
    let occupied = counts.iter().filter(|&&c| c > 0).count().max(1);
    let quota = budget.div_ceil(occupied).max(1);
    let mut chosen = vec![false; w * h];
    let mut how_many = 0;
    let mut cell: Vec<(f32, u32)> = Vec::with_capacity(CELL_PX * CELL_PX);
    for (k, &count) in counts.iter().enumerate() {
        if count == 0 {
            continue;
        }
        let (y0, x0) = ((k / cells_x) * CELL_PX, (k % cells_x) * CELL_PX);
        let x1 = (x0 + CELL_PX).min(w);
        cell.clear();
        for y in y0..(y0 + CELL_PX).min(h) {
            let from = y * w;
            for (x, &g) in (x0..x1).zip(&gradient[from + x0..from + x1]) {
                if g >= 0.0 {
                    cell.push((g, (from + x) as u32));
                }
            }
        }
        let strongest = if cell.len() > quota {
            cell.select_nth_unstable_by(quota, |a, b| b.0.total_cmp(&a.0));
            &cell[..quota]
        } else {
            &cell[..]
        };
        how_many += strongest.len();
        for &(_, i) in strongest {
            chosen[i as usize] = true;
        }
    }
    // In memory order, so that the other frame is sampled along its rows.
    let chosen = chosen
        .iter()
        .enumerate()
        .filter_map(|(i, &c)| c.then_some(i as u32));
    let mut t = Template {
        x: Vec::with_capacity(how_many),
        y: Vec::with_capacity(how_many),
        t: Vec::with_capacity(how_many),
        gx: Vec::with_capacity(how_many),
        gy: Vec::with_capacity(how_many),
    };
    for i in chosen {
        let i = i as usize;
        let (x, y) = (i % w, i / w);
        t.x.push(((level.c0 + x as i64) as f64 * r + 0.5 * r - cx) as f32);
        t.y.push((-((level.q0 + y as i64) as f64 * r + 0.5 * r) - cy) as f32);
        t.t.push(value[i]);
        t.gx.push(((value[i + 1] - value[i - 1]) as f64 / (2.0 * r)) as f32);
        t.gy.push((-(value[i + w] - value[i - w]) as f64 / (2.0 * r)) as f32);
    }
    t
}
