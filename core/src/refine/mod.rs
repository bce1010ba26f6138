//! Refinement of a query frame's coarse pose against its level's mosaic (spec §4.4):
//! candidates over the axial × traverse × heading window around the coarse pose are
//! scored by `refine.score` (`paper_sad` by default) with the minimum-overlap rule.
//!
//! Search: the whole window on the coarsest level of a pyramid (the score surface
//! reported to reviewers, and the confidence `ratio`: `1 - best / alt`, `alt` the lowest
//! score further than `exclusion_m` from the best), then the best candidates descend to
//! full resolution and the winner is refined to sub-pixel accuracy by parabola fits
//! ([`refine`]). [`SearchOptions::exhaustive`] scores every candidate at full resolution.

mod query;
mod score;

pub use score::ScoreKind;

use std::collections::HashMap;

use crate::camera::Camera;
use crate::geometry::{Pose2, wrap_angle};
use crate::imageio::GrayImage;
use crate::params::{MosaicParams, RefineParams};
use crate::preprocess::PreparedFrame;
use query::QueryPatches;
use score::score_at;

/// A level's mosaic layers in the global pixel grid.
#[derive(Clone, Copy, Debug)]
pub struct MosaicView<'a> {
    pub resolution_m: f64,
    /// Global pixel index of column 0 / row 0.
    pub c0: i64,
    pub q0: i64,
    pub width: usize,
    pub height: usize,
    pub m: &'a [u8],
    /// Validity, 0 or 1.
    pub v: &'a [u8],
    /// The accordance weight where valid, 0 elsewhere: the score's per-pixel weight.
    pub wv: &'a [u16],
}

/// `W` where `V`, else 0.
fn valid_weights(v: &[u8], w: &[u16]) -> Vec<u16> {
    v.iter()
        .zip(w)
        .map(|(&v, &w)| if v != 0 { w } else { 0 })
        .collect()
}

/// Every level's layers in memory, ready for refinement.
#[derive(Clone, Debug)]
pub struct RefineMap {
    pub resolution_m: f64,
    pub levels: Vec<RefineLevel>,
}

/// One level's layers and its place in the global pixel grid.
#[derive(Clone, Debug)]
pub struct RefineLevel {
    pub level: Option<String>,
    pub c0: i64,
    pub q0: i64,
    pub layers: crate::map::LevelLayers,
    /// Coarser copies (factors 2, 4, 8), built on first use.
    pyramid: std::sync::OnceLock<Vec<Coarse>>,
    /// `W` where `V`, else 0, at full resolution, built on first use.
    weights: std::sync::OnceLock<Vec<u16>>,
}

/// Layers downsampled by `factor` in the same global grid (pixel `C` covers fine
/// pixels `C * factor ..`): M averaged over valid pixels, V where at least half are
/// valid, W summed.
#[derive(Clone, Debug)]
struct Coarse {
    factor: usize,
    c0: i64,
    q0: i64,
    width: usize,
    height: usize,
    m: Vec<u8>,
    v: Vec<u8>,
    /// Summed `W` where valid, 0 elsewhere.
    wv: Vec<u16>,
}

/// Below the full resolution, candidates scoring more than this fraction above the
/// level's best are not followed further (unless the surface is ambiguous).
const SEED_MARGIN: f64 = 0.1;

/// Pyramid factors, coarsest first; 1 is the map itself.
const FACTORS: [usize; 4] = [8, 4, 2, 1];

/// Per-cell sums over blocks of a grid: valid values, valid pixels and their weights.
struct BlockSums {
    c0: i64,
    q0: i64,
    width: usize,
    height: usize,
    sum: Vec<u32>,
    count: Vec<u32>,
    wsum: Vec<u32>,
}

impl BlockSums {
    /// Sums over `f` × `f` blocks of a `width` × `height` grid at global `(c0, q0)`,
    /// `pixel(i)` giving each pixel's (value sum, count, weight sum).
    fn of(
        c0: i64,
        q0: i64,
        width: usize,
        height: usize,
        f: usize,
        pixel: impl Fn(usize) -> (u32, u32, u32),
    ) -> BlockSums {
        let fi = f as i64;
        let (cc0, cq0) = (c0.div_euclid(fi), q0.div_euclid(fi));
        let cw = ((c0 + width as i64 - 1).div_euclid(fi) - cc0 + 1).max(0) as usize;
        let ch = ((q0 + height as i64 - 1).div_euclid(fi) - cq0 + 1).max(0) as usize;
        let n = cw * ch;
        let (mut sum, mut count, mut wsum) = (vec![0u32; n], vec![0u32; n], vec![0u32; n]);
        let column_to_cell: Vec<usize> = (0..width)
            .map(|col| ((c0 + col as i64).div_euclid(fi) - cc0) as usize)
            .collect();
        for row in 0..height {
            let cy = ((q0 + row as i64).div_euclid(fi) - cq0) as usize;
            let (sum, count, wsum) = (
                &mut sum[cy * cw..(cy + 1) * cw],
                &mut count[cy * cw..(cy + 1) * cw],
                &mut wsum[cy * cw..(cy + 1) * cw],
            );
            for (col, &cx) in column_to_cell.iter().enumerate() {
                let (s, c, w) = pixel(row * width + col);
                sum[cx] += s;
                count[cx] += c;
                wsum[cx] = wsum[cx].saturating_add(w);
            }
        }
        BlockSums {
            c0: cc0,
            q0: cq0,
            width: cw,
            height: ch,
            sum,
            count,
            wsum,
        }
    }

    /// The same sums over blocks twice as large.
    fn halved(&self) -> BlockSums {
        BlockSums::of(self.c0, self.q0, self.width, self.height, 2, |i| {
            (self.sum[i], self.count[i], self.wsum[i])
        })
    }

    /// The coarse layers: M the rounded mean over valid pixels, V where at least half
    /// of the `factor` × `factor` pixels are valid, W summed where V.
    fn layers(&self, factor: usize) -> Coarse {
        let full = (factor * factor) as u32;
        let v: Vec<u8> = self.count.iter().map(|&c| (2 * c >= full) as u8).collect();
        let wv = self
            .wsum
            .iter()
            .zip(&v)
            .map(|(&x, &v)| {
                if v != 0 {
                    x.min(u16::MAX as u32) as u16
                } else {
                    0
                }
            })
            .collect();
        Coarse {
            factor,
            c0: self.c0,
            q0: self.q0,
            width: self.width,
            height: self.height,
            m: self
                .sum
                .iter()
                .zip(&self.count)
                .map(|(&s, &c)| (s + c / 2).checked_div(c).unwrap_or(0) as u8)
                .collect(),
            v,
            wv,
        }
    }
}

/// Layers downsampled by 2, 4 and 8 from a `width` × `height` grid at global
/// `(c0, q0)`, `pixel(i)` giving each pixel's (value, 0/1 validity, weight): the sums
/// of each level come from the level below (block sums add up exactly, so this equals
/// summing each block directly).
fn downsample_pyramid(
    c0: i64,
    q0: i64,
    width: usize,
    height: usize,
    pixel: impl Fn(usize) -> (u32, u32, u32),
) -> Vec<Coarse> {
    let mut sums = BlockSums::of(c0, q0, width, height, 2, |i| {
        let (value, valid, weight) = pixel(i);
        (valid * value, valid, valid * weight)
    });
    let mut levels = vec![sums.layers(2)];
    for factor in [4, 8] {
        sums = sums.halved();
        levels.push(sums.layers(factor));
    }
    levels
}

impl Coarse {
    fn view(&self, resolution_m: f64) -> MosaicView<'_> {
        MosaicView {
            resolution_m: resolution_m * self.factor as f64,
            c0: self.c0,
            q0: self.q0,
            width: self.width,
            height: self.height,
            m: &self.m,
            v: &self.v,
            wv: &self.wv,
        }
    }
}

/// A query patch downsampled the same way (values averaged over valid pixels), at
/// factors 2, 4 and 8.
fn downsample_query(q: &PreparedFrame) -> Vec<(usize, PreparedFrame)> {
    let (w, h) = (q.rect.width as usize, q.rect.height as usize);
    if q.value.len() < w * h || q.valid.len() < w * h {
        return Vec::new();
    }
    downsample_pyramid(q.rect.c0, q.rect.q0, w, h, |i| {
        (q.value[i] as u32, (q.valid[i] != 0) as u32, 1)
    })
    .into_iter()
    .map(|c| {
        let frame = PreparedFrame {
            rect: crate::preprocess::PixelRect {
                c0: c.c0,
                q0: c.q0,
                width: c.width as u32,
                height: c.height as u32,
            },
            value: c.m,
            valid: c.v,
        };
        (c.factor, frame)
    })
    .collect()
}

impl RefineMap {
    /// Reads every level of a map folder.
    pub fn from_map(map: &crate::map::Map) -> crate::error::Result<RefineMap> {
        let mut levels = Vec::new();
        let mut resolution_m = map.manifest.params.mosaic.resolution_m;
        for level in &map.manifest.levels {
            resolution_m = level.resolution_m;
            levels.push(RefineLevel {
                level: level.level.clone(),
                c0: (level.x_min / level.resolution_m).round() as i64,
                q0: (-level.y_max / level.resolution_m).round() as i64,
                layers: map.read_layers(level)?,
                pyramid: std::sync::OnceLock::new(),
                weights: std::sync::OnceLock::new(),
            });
        }
        Ok(RefineMap {
            resolution_m,
            levels,
        })
    }

    /// Takes the layers of mosaics just built.
    pub fn from_built(
        built: &mut crate::mosaic::BuiltMap,
        resolution_m: f64,
    ) -> std::io::Result<RefineMap> {
        let mut levels = Vec::new();
        for mosaic in built.levels.iter_mut().filter(|m| m.frames_added > 0) {
            let b = mosaic.bounds;
            let (m, v, w) = mosaic.read_rect(b)?;
            levels.push(RefineLevel {
                level: mosaic.level.clone(),
                c0: b.c0,
                q0: b.q0,
                layers: crate::map::LevelLayers {
                    width: b.width,
                    height: b.height,
                    m,
                    v: v.iter().map(|&x| (x != 0) as u8).collect(),
                    w,
                },
                pyramid: std::sync::OnceLock::new(),
                weights: std::sync::OnceLock::new(),
            });
        }
        Ok(RefineMap {
            resolution_m,
            levels,
        })
    }

    /// The level by name.
    pub fn level(&self, level: &Option<String>) -> Option<&RefineLevel> {
        self.levels.iter().find(|l| &l.level == level)
    }
}

impl RefineLevel {
    /// A level from its layers and the global pixel of their top-left corner.
    pub fn new(level: Option<String>, c0: i64, q0: i64, layers: crate::map::LevelLayers) -> Self {
        Self {
            level,
            c0,
            q0,
            layers,
            pyramid: std::sync::OnceLock::new(),
            weights: std::sync::OnceLock::new(),
        }
    }

    /// The level at pyramid factor `f` (1, 2, 4 or 8).
    fn at_factor(&self, f: usize, resolution_m: f64) -> MosaicView<'_> {
        if f == 1 {
            return MosaicView {
                resolution_m,
                c0: self.c0,
                q0: self.q0,
                width: self.layers.width as usize,
                height: self.layers.height as usize,
                m: &self.layers.m,
                v: &self.layers.v,
                wv: self
                    .weights
                    .get_or_init(|| valid_weights(&self.layers.v, &self.layers.w)),
            };
        }
        let pyramid = self.pyramid.get_or_init(|| {
            let l = &self.layers;
            let (w, h) = (l.width as usize, l.height as usize);
            if l.m.len() < w * h || l.v.len() < w * h || l.w.len() < w * h {
                return Vec::new();
            }
            downsample_pyramid(self.c0, self.q0, w, h, |i| {
                (l.m[i] as u32, (l.v[i] != 0) as u32, l.w[i] as u32)
            })
        });
        match pyramid.iter().find(|c| c.factor == f) {
            Some(c) => c.view(resolution_m),
            None => self.at_factor(1, resolution_m),
        }
    }
}

/// Scores of the candidate grid for one heading (`NaN` where invalid).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SurfaceSlice {
    /// Heading offset from the coarse heading, radians.
    pub heading_offset_rad: f64,
    pub scores: Vec<f32>,
}

/// The score surface: candidate shifts `dx, dy` (mosaic pixels) from `-half_x..=half_x`
/// and `-half_y..=half_y` in steps of `stride`, per heading.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ScoreSurface {
    pub stride: usize,
    pub half_x: i64,
    pub half_y: i64,
    pub nx: usize,
    pub ny: usize,
    pub slices: Vec<SurfaceSlice>,
    /// Best and runner-up cells `(slice, ix, iy)`.
    pub best: Option<(usize, usize, usize)>,
    pub runner_up: Option<(usize, usize, usize)>,
}

/// The outcome of refining one query.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Refinement {
    pub coarse: Pose2,
    /// The best fit (sub-pixel), whether applied or not.
    pub refined: Pose2,
    /// `refined` when applied, else `coarse`.
    pub final_pose: Pose2,
    pub applied: bool,
    /// Best score (full resolution).
    pub score: f64,
    pub alt_score: f64,
    pub confidence: f64,
    pub overlap: f64,
    pub surface: ScoreSurface,
    /// Why the refinement was not applied, when it was not.
    pub reason: Option<String>,
}

/// Search settings beyond the parameters.
#[derive(Clone, Copy, Debug)]
pub struct SearchOptions {
    /// Every candidate at full resolution (slow; for checking the fast search).
    pub exhaustive: bool,
    /// Candidates of the coarsest level followed down the pyramid.
    pub keep: usize,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self {
            exhaustive: false,
            keep: 6,
        }
    }
}

fn in_window(dx: i64, dy: i64, r: f64, heading: f64, p: &RefineParams) -> bool {
    // World displacement of a shift: +dx is +x, +dy is -y.
    let (ex, ey) = (dx as f64 * r, -(dy as f64) * r);
    let (s, c) = heading.sin_cos();
    let axial = ex * c + ey * s;
    let traverse = -ex * s + ey * c;
    axial.abs() <= p.axial_m + 1e-9 && traverse.abs() <= p.traverse_m + 1e-9
}

/// Sub-pixel offset of the minimum of a parabola through three samples.
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if !(a.is_finite() && b.is_finite() && c.is_finite()) || d <= 1e-12 {
        return 0.0;
    }
    (0.5 * (a - c) / d).clamp(-0.5, 0.5)
}

/// Moves `at` (heading index, dx, dy) to the best of its neighbours (one pixel, and
/// `turn` heading steps up to index `last`) until none is better than `best`; returns
/// where it stopped and its score.
fn descend(
    score_of: &mut impl FnMut(usize, i64, i64) -> f64,
    mut at: (usize, i64, i64),
    mut best: f64,
    turn: usize,
    last: usize,
) -> ((usize, i64, i64), f64) {
    for _ in 0..32 {
        let mut moved = None;
        for kk in at.0.saturating_sub(turn)..=(at.0 + turn).min(last) {
            for dy in at.2 - 1..=at.2 + 1 {
                for dx in at.1 - 1..=at.1 + 1 {
                    let s = score_of(kk, dx, dy);
                    if s < best {
                        best = s;
                        moved = Some((kk, dx, dy));
                    }
                }
            }
        }
        match moved {
            Some(m) => at = m,
            None => break,
        }
    }
    (at, best)
}

/// Indices of `n` headings taken every `stride`-th from the centre, both ends included:
/// the headings scored on the coarsest level.
fn heading_set(n: usize, stride: usize) -> Vec<usize> {
    let centre = n / 2;
    let stride = stride.max(1);
    let mut ks: Vec<usize> = (0..n)
        .filter(|&k| k.abs_diff(centre) % stride == 0)
        .collect();
    for end in [0, n.saturating_sub(1)] {
        if n > 0 && !ks.contains(&end) {
            ks.push(end);
        }
    }
    ks.sort_unstable();
    ks
}

/// Refines `coarse` (`world_from_vehicle`) for a query frame from `camera` against
/// one level of the map.
///
/// The whole window is scored on the coarsest level of a pyramid (8 cm at the default
/// 1 cm/px) at headings a few steps apart, as many as keep the window's farthest corner
/// within half a coarse pixel of some scored heading: that is the score surface, and
/// the confidence comes from it. The best `keep` distinct candidates are then followed
/// down the pyramid: at each level a candidate moves to the best of its neighbours (one
/// pixel; one heading step where a step turns the corner by half a pixel or more) until
/// none is better; candidates that end in the same basin merge, and the better half goes
/// on, less those clearly worse than the best. Where the surface is ambiguous (confidence
/// below the threshold) four times as many are followed, all to full resolution.
/// Patches below full resolution are rotated from one exact patch. At full resolution,
/// where each heading costs an exact warp of the query, position and heading are
/// searched in turn, and the winner is refined to sub-pixel accuracy by parabolas in x,
/// y and heading. `exhaustive` scores every candidate at full resolution instead.
#[allow(clippy::too_many_arguments)]
pub fn refine(
    level: &RefineLevel,
    resolution_m: f64,
    image: &GrayImage,
    camera: &Camera,
    coarse: Pose2,
    params: &RefineParams,
    mosaic: &MosaicParams,
    options: SearchOptions,
) -> Refinement {
    let r = resolution_m;
    let kind = ScoreKind::from_name(&params.score).unwrap_or(ScoreKind::PaperSad);
    let steps = (params.rot_rad / params.rot_step_rad + 1e-9).floor() as i64;
    let offsets: Vec<f64> = (-steps..=steps)
        .map(|k| k as f64 * params.rot_step_rad)
        .collect();
    let mut patches = QueryPatches::new(
        image,
        camera,
        coarse,
        &offsets,
        r,
        mosaic.l_patch,
        params.gamma_q,
        [params.query_width_m, params.query_height_m],
    );
    let factors: &[usize] = if options.exhaustive { &[1] } else { &FACTORS };

    // The whole window on the coarsest level.
    let f0 = factors[0];
    let view0 = level.at_factor(f0, r);
    let r0 = r * f0 as f64;
    // The window is a rectangle turned by the coarse heading: the grid covers its
    // bounding box.
    let (sin, cos) = coarse.theta.sin_cos();
    let extent = |a: f64, b: f64| (((a + b) / r0 + 1e-9).ceil() as i64).max(0);
    let half_x = extent(params.axial_m * cos.abs(), params.traverse_m * sin.abs());
    let half_y = extent(params.axial_m * sin.abs(), params.traverse_m * cos.abs());
    let (nx, ny) = ((2 * half_x + 1) as usize, (2 * half_y + 1) as usize);
    // How far one heading step moves the window's farthest corner.
    let reach_m = {
        let v = camera.vehicle_from_camera;
        let (hx, hy) = (params.query_width_m / 2.0, params.query_height_m / 2.0);
        (v.x.abs() + hx).hypot(v.y.abs() + hy)
    };
    let stride = if f0 == 1 {
        1
    } else {
        ((0.5 * r0 / (reach_m * params.rot_step_rad).max(1e-9)).floor() as usize).clamp(1, 8)
    };
    let mut slices = Vec::new();
    let mut cells: Vec<(f64, usize, usize, usize)> = Vec::new();
    for k in heading_set(offsets.len(), stride) {
        let query = patches.get(k, f0);
        let slice = slices.len();
        let mut scores = vec![f32::NAN; nx * ny];
        for iy in 0..ny {
            let dy = iy as i64 - half_y;
            for ix in 0..nx {
                let dx = ix as i64 - half_x;
                if !in_window(dx, dy, r0, coarse.theta, params) {
                    continue;
                }
                let (score, overlap) = score_at(kind, &view0, &query, dx, dy);
                if overlap >= params.min_overlap && score.is_finite() {
                    scores[iy * nx + ix] = score as f32;
                    cells.push((score, slice, ix, iy));
                }
            }
        }
        slices.push((k, scores));
    }
    let heading_of_slice: Vec<usize> = slices.iter().map(|(k, _)| *k).collect();
    let mut surface = ScoreSurface {
        stride: f0,
        half_x: half_x * f0 as i64,
        half_y: half_y * f0 as i64,
        nx,
        ny,
        slices: slices
            .into_iter()
            .map(|(k, scores)| SurfaceSlice {
                heading_offset_rad: offsets[k],
                scores,
            })
            .collect(),
        best: None,
        runner_up: None,
    };
    let none = |surface: ScoreSurface, reason: &str| Refinement {
        coarse,
        refined: coarse,
        final_pose: coarse,
        applied: false,
        score: f64::INFINITY,
        alt_score: f64::INFINITY,
        confidence: 0.0,
        overlap: 0.0,
        surface,
        reason: Some(reason.to_string()),
    };
    if cells.is_empty() {
        return none(surface, "no candidate overlaps the mosaic enough");
    }
    cells.sort_by(|a, b| a.0.total_cmp(&b.0));
    let cell_m = |a: (usize, usize, usize), b: (usize, usize, usize)| {
        (((a.1 as f64 - b.1 as f64).powi(2) + (a.2 as f64 - b.2 as f64).powi(2)).sqrt()) * r0
    };
    let best_cell = (cells[0].1, cells[0].2, cells[0].3);
    surface.best = Some(best_cell);
    let alt = cells
        .iter()
        .find(|c| cell_m((c.1, c.2, c.3), best_cell) > params.exclusion_m.max(r0 * 1.5));
    surface.runner_up = alt.map(|c| (c.1, c.2, c.3));
    let alt_score = alt.map(|c| c.0).unwrap_or(f64::INFINITY);
    let confidence = if alt_score.is_finite() && alt_score > 0.0 {
        (1.0 - cells[0].0 / alt_score).max(0.0)
    } else {
        0.0
    };

    // The best distinct candidates: (score, heading index, dx, dy). Where the surface
    // is ambiguous the coarse level cannot tell the basins apart, so four times as many
    // are followed, all of them to full resolution: the best fit then is the true
    // minimum of the window, as an exhaustive search would find it.
    let ambiguous = confidence < params.threshold;
    let keep = options.keep.max(1) * if ambiguous { 4 } else { 1 };
    let mut seeds: Vec<(f64, usize, i64, i64)> = Vec::new();
    for c in &cells {
        if seeds.len() >= keep {
            break;
        }
        let (k, dx, dy) = (
            heading_of_slice[c.1],
            c.2 as i64 - half_x,
            c.3 as i64 - half_y,
        );
        if seeds
            .iter()
            .all(|s| s.1.abs_diff(k) > stride || (s.2 - dx).abs() > 1 || (s.3 - dy).abs() > 1)
        {
            seeds.push((c.0, k, dx, dy));
        }
    }
    // Raw (score, overlap) per (factor, heading, dx, dy), shared by the descent and the
    // sub-pixel fit.
    let mut raw: HashMap<(usize, usize, i64, i64), (f64, f64)> = HashMap::new();
    let mut raw_at = |f: usize, k: usize, dx: i64, dy: i64| -> (f64, f64) {
        *raw.entry((f, k, dx, dy))
            .or_insert_with(|| score_at(kind, &level.at_factor(f, r), &patches.get(k, f), dx, dy))
    };
    let overlapping = |(score, overlap): (f64, f64)| {
        if overlap >= params.min_overlap {
            score
        } else {
            f64::INFINITY
        }
    };
    let last = offsets.len() - 1;
    let mut previous = f0;
    for &f in &factors[1..] {
        let rf = r * f as f64;
        let scale = (previous / f) as i64;
        // Heading moves only where a step turns the far corner by half a pixel or more.
        let turn = (reach_m * params.rot_step_rad >= 0.5 * rf) as usize;
        let mut score_of = |k: usize, dx: i64, dy: i64| -> f64 {
            if !in_window(dx, dy, rf, coarse.theta, params) {
                return f64::INFINITY;
            }
            overlapping(raw_at(f, k, dx, dy))
        };
        let mut next: Vec<(f64, usize, i64, i64)> = Vec::with_capacity(seeds.len());
        for &(_, k, sx, sy) in &seeds {
            // Descend from the seed's position at this resolution.
            let start = (k, sx * scale, sy * scale);
            let mut best = score_of(start.0, start.1, start.2);
            let mut at;
            if f > 1 {
                (at, best) = descend(&mut score_of, start, best, turn, last);
            } else {
                // Full resolution: each heading costs an exact warp, so position and
                // heading are searched in turn: the position's neighbours at this
                // heading, then the neighbouring headings at that position.
                at = start;
                for _ in 0..=2 * last {
                    (at, best) = descend(&mut score_of, at, best, 0, last);
                    let mut turned = None;
                    for kk in [at.0.wrapping_sub(1), at.0 + 1] {
                        if kk <= last {
                            let s = score_of(kk, at.1, at.2);
                            if s < best {
                                best = s;
                                turned = Some((kk, at.1, at.2));
                            }
                        }
                    }
                    match turned {
                        Some(t) => at = t,
                        None => break,
                    }
                }
            }
            if best.is_finite() {
                next.push((best, at.0, at.1, at.2));
            }
        }
        next.sort_by(|a, b| a.0.total_cmp(&b.0));
        // Candidates that ended in the same basin (within a pixel and a heading step of
        // a better one) are one.
        let mut distinct: Vec<(f64, usize, i64, i64)> = Vec::with_capacity(next.len());
        for c in next {
            if distinct
                .iter()
                .all(|d| d.1.abs_diff(c.1) > 1 || (d.2 - c.2).abs() > 1 || (d.3 - c.3).abs() > 1)
            {
                distinct.push(c);
            }
        }
        let mut next = distinct;
        if !ambiguous {
            // A clear surface: the better half goes on, less those scoring clearly
            // worse than the best (more than `SEED_MARGIN` above it).
            let limit = next.first().map_or(0.0, |b| b.0 * (1.0 + SEED_MARGIN));
            next.retain(|c| c.0 <= limit);
            next.truncate((seeds.len() / 2).max(1));
        }
        seeds = next;
        previous = f;
    }
    let Some(&(score, k, dx, dy)) = seeds.first() else {
        return none(surface, "no candidate overlaps the mosaic enough");
    };
    let (_, overlap) = raw_at(1, k, dx, dy);
    // Sub-pixel: parabolas through the neighbours in x, y and heading.
    let mut at = |kk: usize, x: i64, y: i64| overlapping(raw_at(1, kk, x, y));
    let fx = parabola(at(k, dx - 1, dy), score, at(k, dx + 1, dy));
    let fy = parabola(at(k, dx, dy - 1), score, at(k, dx, dy + 1));
    let fk = if k > 0 && k < last {
        parabola(at(k - 1, dx, dy), score, at(k + 1, dx, dy))
    } else {
        0.0
    };
    let heading = wrap_angle(coarse.theta + offsets[k] + fk * params.rot_step_rad);
    let refined = Pose2::new(
        coarse.x + (dx as f64 + fx) * r,
        coarse.y - (dy as f64 + fy) * r,
        heading,
    );
    let applied = confidence >= params.threshold;
    Refinement {
        coarse,
        refined,
        final_pose: if applied { refined } else { coarse },
        applied,
        score,
        alt_score,
        confidence,
        overlap,
        surface,
        reason: (!applied).then(|| {
            format!(
                "confidence {confidence:.3} below the threshold {:.3}",
                params.threshold
            )
        }),
    }
}
