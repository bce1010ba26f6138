//! Refinement of a query frame's coarse pose against its level's mosaic (spec §4.4):
//! the query is warped onto the mosaic grid at each candidate heading (one inverse
//! mapping from the raw frame, patch-normalised with `gamma_q`), then scored at every
//! candidate position of the axial × traverse window, one mosaic pixel apart.
//!
//! Search: the score is first evaluated on every `stride`-th query pixel at every
//! `stride`-th shift (the score surface reported to reviewers), then the best few
//! candidates are searched again pixel by pixel on all query pixels, and the winner is
//! refined to sub-pixel accuracy by parabola fits. `stride = 1` is the exhaustive
//! search. Confidence (`ratio`): `1 - best / alt`, `alt` the lowest score of the
//! surface further than `exclusion_m` from the best.

use crate::camera::Camera;
use crate::geometry::{Pose2, wrap_angle};
use crate::imageio::GrayImage;
use crate::params::{MosaicParams, RefineParams};
use crate::preprocess::{PreparedFrame, ProjectionTable, prepare_frame};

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
    pub v: &'a [u8],
    pub w: &'a [u16],
}

impl<'a> MosaicView<'a> {
    /// A view of layers read from a map folder.
    pub fn new(level: &crate::map::MapLevel, layers: &'a crate::map::LevelLayers) -> Self {
        let r = level.resolution_m;
        Self {
            resolution_m: r,
            c0: (level.x_min / r).round() as i64,
            q0: (-level.y_max / r).round() as i64,
            width: layers.width as usize,
            height: layers.height as usize,
            m: &layers.m,
            v: &layers.v,
            w: &layers.w,
        }
    }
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
            });
        }
        Ok(RefineMap {
            resolution_m,
            levels,
        })
    }

    /// The view of a level by name.
    pub fn view(&self, level: &Option<String>) -> Option<MosaicView<'_>> {
        let l = self.levels.iter().find(|l| &l.level == level)?;
        Some(MosaicView {
            resolution_m: self.resolution_m,
            c0: l.c0,
            q0: l.q0,
            width: l.layers.width as usize,
            height: l.layers.height as usize,
            m: &l.layers.m,
            v: &l.layers.v,
            w: &l.layers.w,
        })
    }
}

/// `paper_sad` at one candidate: the W-weighted mean absolute difference over query
/// pixels (every `stride`-th) on valid mosaic pixels, and the overlap fraction.
fn paper_sad(
    view: &MosaicView,
    query: &PreparedFrame,
    dx: i64,
    dy: i64,
    stride: usize,
) -> (f64, f64) {
    let rect = query.rect;
    let (w, h) = (rect.width as usize, rect.height as usize);
    let (mut num, mut den, mut overlap, mut total) = (0u64, 0u64, 0u64, 0u64);
    for row in (0..h).step_by(stride) {
        let q = rect.q0 + row as i64 + dy;
        let y = q - view.q0;
        let row_ok = y >= 0 && (y as usize) < view.height;
        for col in (0..w).step_by(stride) {
            let i = row * w + col;
            if query.valid[i] == 0 {
                continue;
            }
            total += 1;
            if !row_ok {
                continue;
            }
            let x = rect.c0 + col as i64 + dx - view.c0;
            if x < 0 || x as usize >= view.width {
                continue;
            }
            let j = y as usize * view.width + x as usize;
            if view.v[j] == 0 {
                continue;
            }
            overlap += 1;
            let weight = view.w[j] as u64;
            num += weight * (query.value[i] as i64 - view.m[j] as i64).unsigned_abs();
            den += weight;
        }
    }
    let overlap = if total > 0 {
        overlap as f64 / total as f64
    } else {
        0.0
    };
    let score = if den > 0 {
        num as f64 / den as f64
    } else {
        f64::INFINITY
    };
    (score, overlap)
}

/// Scores of the candidate grid for one heading (`NaN` where invalid).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SurfaceSlice {
    /// Heading offset from the coarse heading, radians.
    pub heading_offset_rad: f64,
    pub scores: Vec<f32>,
}

/// The score surface: candidate shifts `dx, dy` (mosaic pixels) from `-half..=half`
/// in steps of `stride`, per heading.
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
    /// Query-pixel and shift stride of the first pass; 1 = exhaustive.
    pub stride: usize,
    /// Candidates of the first pass searched again at full resolution.
    pub keep: usize,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self { stride: 4, keep: 4 }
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

/// Refines `coarse` (`world_from_vehicle`) for a query frame from `camera`.
pub fn refine(
    view: &MosaicView,
    image: &GrayImage,
    camera: &Camera,
    coarse: Pose2,
    params: &RefineParams,
    mosaic: &MosaicParams,
    options: SearchOptions,
) -> Refinement {
    let r = view.resolution_m;
    let table = ProjectionTable::new(camera, r * 4.0);
    let steps = (params.rot_rad / params.rot_step_rad + 1e-9).floor() as i64;
    let offsets: Vec<f64> = (-steps..=steps)
        .map(|k| k as f64 * params.rot_step_rad)
        .collect();
    let queries: Vec<PreparedFrame> = offsets
        .iter()
        .map(|off| {
            let pose = Pose2::new(coarse.x, coarse.y, wrap_angle(coarse.theta + off));
            prepare_frame(
                image,
                &table,
                &(pose * camera.vehicle_from_camera),
                r,
                mosaic.l_patch,
                params.gamma_q,
                None,
            )
        })
        .collect();
    let stride = options.stride.max(1);
    let half_x = ((params.axial_m.max(params.traverse_m) / r).ceil() as i64).max(0);
    let half_y = half_x;
    let nx = (2 * half_x) as usize / stride + 1;
    let ny = (2 * half_y) as usize / stride + 1;
    let mut slices = Vec::with_capacity(offsets.len());
    let mut cells: Vec<(f64, usize, usize, usize)> = Vec::new();
    for (k, query) in queries.iter().enumerate() {
        let mut scores = vec![f32::NAN; nx * ny];
        for iy in 0..ny {
            let dy = -half_y + (iy * stride) as i64;
            for ix in 0..nx {
                let dx = -half_x + (ix * stride) as i64;
                if !in_window(dx, dy, r, coarse.theta, params) {
                    continue;
                }
                let (score, overlap) = paper_sad(view, query, dx, dy, stride);
                if overlap >= params.min_overlap && score.is_finite() {
                    scores[iy * nx + ix] = score as f32;
                    cells.push((score, k, ix, iy));
                }
            }
        }
        slices.push(SurfaceSlice {
            heading_offset_rad: offsets[k],
            scores,
        });
    }
    let mut surface = ScoreSurface {
        stride,
        half_x,
        half_y,
        nx,
        ny,
        slices,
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
    let shift = |ix: usize, iy: usize| {
        (
            -half_x + (ix * stride) as i64,
            -half_y + (iy * stride) as i64,
        )
    };
    let distance_m = |a: (usize, usize, usize), b: (usize, usize, usize)| {
        let ((ax, ay), (bx, by)) = (shift(a.1, a.2), shift(b.1, b.2));
        (((ax - bx) as f64).powi(2) + ((ay - by) as f64).powi(2)).sqrt() * r
    };
    let best_cell = (cells[0].1, cells[0].2, cells[0].3);
    surface.best = Some(best_cell);
    let alt = cells
        .iter()
        .find(|c| distance_m((c.1, c.2, c.3), best_cell) > params.exclusion_m);
    surface.runner_up = alt.map(|c| (c.1, c.2, c.3));
    let alt_score = alt.map(|c| c.0).unwrap_or(f64::INFINITY);
    let confidence = if alt_score.is_finite() && alt_score > 0.0 {
        (1.0 - cells[0].0 / alt_score).max(0.0)
    } else {
        0.0
    };

    // Second pass: the best few distinct candidates, pixel by pixel, all query pixels.
    let mut seeds: Vec<(usize, i64, i64)> = Vec::new();
    for c in &cells {
        if seeds.len() >= options.keep.max(1) {
            break;
        }
        let (dx, dy) = shift(c.2, c.3);
        if seeds.iter().all(|s| {
            s.0 != c.1 || (s.1 - dx).abs() > stride as i64 || (s.2 - dy).abs() > stride as i64
        }) {
            seeds.push((c.1, dx, dy));
        }
    }
    let mut best = (f64::INFINITY, 0usize, 0i64, 0i64, 0.0f64);
    let reach = if stride > 1 { stride as i64 } else { 0 };
    for &(k, sx, sy) in &seeds {
        let neighbours = k.saturating_sub(1)..=(k + 1).min(queries.len() - 1);
        for (kk, query) in queries
            .iter()
            .enumerate()
            .filter(|(kk, _)| neighbours.contains(kk))
        {
            for dy in sy - reach..=sy + reach {
                for dx in sx - reach..=sx + reach {
                    if !in_window(dx, dy, r, coarse.theta, params) {
                        continue;
                    }
                    let (score, overlap) = paper_sad(view, query, dx, dy, 1);
                    if overlap >= params.min_overlap && score < best.0 {
                        best = (score, kk, dx, dy, overlap);
                    }
                }
            }
        }
    }
    let (score, k, dx, dy, overlap) = best;
    if !score.is_finite() {
        return none(surface, "no candidate overlaps the mosaic enough");
    }
    // Sub-pixel: parabolas through the neighbours in x, y and heading.
    let at = |kk: usize, x: i64, y: i64| {
        let (s, o) = paper_sad(view, &queries[kk], x, y, 1);
        if o >= params.min_overlap {
            s
        } else {
            f64::INFINITY
        }
    };
    let fx = parabola(at(k, dx - 1, dy), score, at(k, dx + 1, dy));
    let fy = parabola(at(k, dx, dy - 1), score, at(k, dx, dy + 1));
    let fk = if k > 0 && k + 1 < queries.len() {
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
