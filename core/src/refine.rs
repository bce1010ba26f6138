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
    /// Coarser copies (factors 2, 4, 8), built on first use.
    pyramid: std::sync::OnceLock<Vec<Coarse>>,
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
    w: Vec<u16>,
}

/// Pyramid factors, coarsest first; 1 is the map itself.
const FACTORS: [usize; 4] = [8, 4, 2, 1];

#[allow(clippy::too_many_arguments)] // the three layers and their place in the grid
fn downsample(
    c0: i64,
    q0: i64,
    width: usize,
    height: usize,
    m: &[u8],
    v: &[u8],
    w: &[u16],
    f: usize,
) -> Coarse {
    let fi = f as i64;
    let (cc0, cq0) = (c0.div_euclid(fi), q0.div_euclid(fi));
    let cw = ((c0 + width as i64 - 1).div_euclid(fi) - cc0 + 1).max(0) as usize;
    let ch = ((q0 + height as i64 - 1).div_euclid(fi) - cq0 + 1).max(0) as usize;
    let n = cw * ch;
    let (mut sum, mut count, mut wsum) = (vec![0u32; n], vec![0u32; n], vec![0u32; n]);
    for row in 0..height {
        let cy = ((q0 + row as i64).div_euclid(fi) - cq0) as usize;
        for col in 0..width {
            let cx = ((c0 + col as i64).div_euclid(fi) - cc0) as usize;
            let (i, j) = (row * width + col, cy * cw + cx);
            if v[i] != 0 {
                sum[j] += m[i] as u32;
                count[j] += 1;
                wsum[j] += w[i] as u32;
            }
        }
    }
    let full = (f * f) as u32;
    let valid: Vec<u8> = count.iter().map(|&c| (2 * c >= full) as u8).collect();
    Coarse {
        factor: f,
        c0: cc0,
        q0: cq0,
        width: cw,
        height: ch,
        m: sum
            .iter()
            .zip(&count)
            .map(|(&s, &c)| (s + c / 2).checked_div(c).unwrap_or(0) as u8)
            .collect(),
        v: valid,
        w: wsum
            .iter()
            .map(|&x| x.min(u16::MAX as u32) as u16)
            .collect(),
    }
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
            w: &self.w,
        }
    }
}

/// A query patch downsampled the same way (values averaged over valid pixels).
fn downsample_query(q: &PreparedFrame, f: usize) -> PreparedFrame {
    if f == 1 {
        return q.clone();
    }
    let ones = vec![1u16; q.value.len()];
    let c = downsample(
        q.rect.c0,
        q.rect.q0,
        q.rect.width as usize,
        q.rect.height as usize,
        &q.value,
        &q.valid,
        &ones,
        f,
    );
    PreparedFrame {
        rect: crate::preprocess::PixelRect {
            c0: c.c0,
            q0: c.q0,
            width: c.width as u32,
            height: c.height as u32,
        },
        value: c.m,
        valid: c.v,
    }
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
                w: &self.layers.w,
            };
        }
        let pyramid = self.pyramid.get_or_init(|| {
            let (w, h) = (self.layers.width as usize, self.layers.height as usize);
            FACTORS
                .iter()
                .filter(|&&f| f > 1)
                .map(|&f| {
                    downsample(
                        self.c0,
                        self.q0,
                        w,
                        h,
                        &self.layers.m,
                        &self.layers.v,
                        &self.layers.w,
                        f,
                    )
                })
                .collect()
        });
        match pyramid.iter().find(|c| c.factor == f) {
            Some(c) => c.view(resolution_m),
            None => self.at_factor(1, resolution_m),
        }
    }
}

/// How a candidate is scored (lower is better), chosen by `refine.score`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScoreKind {
    /// The first paper's: W-weighted mean absolute difference over valid pixels.
    PaperSad,
    /// `1 - ZNCC`, the W-weighted zero-mean normalised cross-correlation: insensitive
    /// to the contrast and brightness differences a new lamp or exposure brings.
    Zncc,
}

impl ScoreKind {
    pub fn from_name(name: &str) -> Option<ScoreKind> {
        match name {
            "paper_sad" => Some(ScoreKind::PaperSad),
            "zncc" => Some(ScoreKind::Zncc),
            _ => None,
        }
    }
}

/// The score at one candidate shift and the overlap fraction (query pixels on valid
/// mosaic pixels over all valid query pixels).
fn score_at(kind: ScoreKind, view: &MosaicView, query: &Patch, dx: i64, dy: i64) -> (f64, f64) {
    let (total, query) = (query.valid_count, &query.frame);
    let rect = query.rect;
    let (w, h) = (rect.width as usize, rect.height as usize);
    // Columns of the query that fall inside the view, the same for every row.
    let x_first = rect.c0 + dx - view.c0;
    let col_lo = (-x_first).clamp(0, w as i64) as usize;
    let col_hi = (view.width as i64 - x_first).clamp(0, w as i64) as usize;
    let mut acc = Sums::default();
    if col_lo < col_hi {
        for row in 0..h {
            let y = rect.q0 + row as i64 + dy - view.q0;
            if y < 0 || y as usize >= view.height {
                continue;
            }
            let q = &query.value[row * w + col_lo..row * w + col_hi];
            let qv = &query.valid[row * w + col_lo..row * w + col_hi];
            let start = y as usize * view.width + (x_first + col_lo as i64) as usize;
            let len = col_hi - col_lo;
            let (m, mv, mw) = (
                &view.m[start..start + len],
                &view.v[start..start + len],
                &view.w[start..start + len],
            );
            match kind {
                ScoreKind::PaperSad => acc.add_sad(q, qv, m, mv, mw),
                ScoreKind::Zncc => acc.add_zncc(q, qv, m, mv, mw),
            }
        }
    }
    let overlap = if total > 0 {
        acc.overlap as f64 / total as f64
    } else {
        0.0
    };
    if acc.sw == 0 {
        return (f64::INFINITY, overlap);
    }
    let n = acc.sw as f64;
    let score = match kind {
        ScoreKind::PaperSad => acc.sad as f64 / n,
        ScoreKind::Zncc => {
            let (mq, mm) = (acc.sq as f64 / n, acc.sm as f64 / n);
            let vq = acc.sqq as f64 / n - mq * mq;
            let vm = acc.smm as f64 / n - mm * mm;
            let cov = acc.sqm as f64 / n - mq * mm;
            if vq <= 1e-9 || vm <= 1e-9 {
                1.0
            } else {
                1.0 - cov / (vq * vm).sqrt()
            }
        }
    };
    (score, overlap)
}

/// A query patch with its count of valid pixels (the overlap's denominator).
#[derive(Clone)]
struct Patch {
    frame: PreparedFrame,
    valid_count: u64,
}

impl Patch {
    fn new(frame: PreparedFrame) -> Patch {
        let valid_count = frame.valid.iter().filter(|&&v| v != 0).count() as u64;
        Patch { frame, valid_count }
    }
}

/// Running sums of a candidate's score: SAD and the weighted moments for ZNCC, over
/// pixels valid in both the query and the mosaic. Written branch-free per run so that
/// it vectorises.
#[derive(Default)]
struct Sums {
    overlap: u64,
    sw: u64,
    sad: u64,
    sq: u64,
    sm: u64,
    sqq: u64,
    smm: u64,
    sqm: u64,
}

impl Sums {
    fn add_sad(&mut self, q: &[u8], qv: &[u8], m: &[u8], mv: &[u8], mw: &[u16]) {
        let (mut overlap, mut sw, mut sad) = (0u32, 0u64, 0u64);
        for ((((&q, &qv), &m), &mv), &mw) in q.iter().zip(qv).zip(m).zip(mv).zip(mw) {
            let both = (qv & mv) as u32;
            let weight = both * mw as u32;
            overlap += both;
            sw += weight as u64;
            sad += (weight * (q as i32 - m as i32).unsigned_abs()) as u64;
        }
        self.overlap += overlap as u64;
        self.sw += sw;
        self.sad += sad;
    }

    fn add_zncc(&mut self, q: &[u8], qv: &[u8], m: &[u8], mv: &[u8], mw: &[u16]) {
        let (mut overlap, mut sw) = (0u32, 0u64);
        let (mut sq, mut sm, mut sqq, mut smm, mut sqm) = (0u64, 0u64, 0u64, 0u64, 0u64);
        for ((((&q, &qv), &m), &mv), &mw) in q.iter().zip(qv).zip(m).zip(mv).zip(mw) {
            let both = (qv & mv) as u64;
            let weight = both * mw as u64;
            let (q, m) = (q as u64, m as u64);
            overlap += both as u32;
            sw += weight;
            sq += weight * q;
            sm += weight * m;
            sqq += weight * q * q;
            smm += weight * m * m;
            sqm += weight * q * m;
        }
        self.overlap += overlap as u64;
        self.sw += sw;
        self.sq += sq;
        self.sm += sm;
        self.sqq += sqq;
        self.smm += smm;
        self.sqm += sqm;
    }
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

/// Refines `coarse` (`world_from_vehicle`) for a query frame from `camera` against
/// one level of the map.
///
/// The query's central `query_width_m` × `query_height_m` is warped at every candidate
/// heading. The whole window is scored on the coarsest level of a pyramid (8 cm at the
/// default 1 cm/px): that is the score surface, and the confidence comes from it. The
/// best `keep` candidates are then followed down the pyramid, each searched again around
/// its position at twice the resolution and at its neighbouring headings, and the
/// winner at full resolution is refined to sub-pixel accuracy by parabola fits.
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
    let table =
        ProjectionTable::new(camera, r * 4.0).cropped(params.query_width_m, params.query_height_m);
    let steps = (params.rot_rad / params.rot_step_rad + 1e-9).floor() as i64;
    let offsets: Vec<f64> = (-steps..=steps)
        .map(|k| k as f64 * params.rot_step_rad)
        .collect();
    let queries: Vec<Patch> = offsets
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
        .map(Patch::new)
        .collect();
    let factors: &[usize] = if options.exhaustive { &[1] } else { &FACTORS };
    // Downsampled query patches, made on first use and shared.
    let mut reduced: std::collections::HashMap<(usize, usize), std::rc::Rc<Patch>> =
        std::collections::HashMap::new();
    let mut query_at = |k: usize, f: usize| -> std::rc::Rc<Patch> {
        reduced
            .entry((k, f))
            .or_insert_with(|| {
                let patch = if f == 1 {
                    queries[k].clone()
                } else {
                    Patch::new(downsample_query(&queries[k].frame, f))
                };
                std::rc::Rc::new(patch)
            })
            .clone()
    };

    // The whole window on the coarsest level.
    let f0 = factors[0];
    let view0 = level.at_factor(f0, r);
    let r0 = r * f0 as f64;
    let half = ((params.axial_m.max(params.traverse_m) / r0).ceil() as i64).max(0);
    let n = (2 * half + 1) as usize;
    let mut slices = Vec::with_capacity(offsets.len());
    let mut cells: Vec<(f64, usize, usize, usize)> = Vec::new();
    for (k, off) in offsets.iter().enumerate() {
        let query = query_at(k, f0);
        let mut scores = vec![f32::NAN; n * n];
        for iy in 0..n {
            let dy = iy as i64 - half;
            for ix in 0..n {
                let dx = ix as i64 - half;
                if !in_window(dx, dy, r0, coarse.theta, params) {
                    continue;
                }
                let (score, overlap) = score_at(kind, &view0, &query, dx, dy);
                if overlap >= params.min_overlap && score.is_finite() {
                    scores[iy * n + ix] = score as f32;
                    cells.push((score, k, ix, iy));
                }
            }
        }
        slices.push(SurfaceSlice {
            heading_offset_rad: *off,
            scores,
        });
    }
    let mut surface = ScoreSurface {
        stride: f0,
        half_x: half * f0 as i64,
        half_y: half * f0 as i64,
        nx: n,
        ny: n,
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

    // Follow the best distinct candidates down the pyramid.
    let mut seeds: Vec<(f64, usize, i64, i64)> = Vec::new();
    for c in &cells {
        if seeds.len() >= options.keep.max(1) {
            break;
        }
        let (dx, dy) = (c.2 as i64 - half, c.3 as i64 - half);
        if seeds
            .iter()
            .all(|s| s.1 != c.1 || (s.2 - dx).abs() > 1 || (s.3 - dy).abs() > 1)
        {
            seeds.push((c.0, c.1, dx, dy));
        }
    }
    let mut previous = f0;
    for &f in &factors[1..] {
        let view = level.at_factor(f, r);
        let rf = r * f as f64;
        let scale = (previous / f) as i64;
        let mut next = Vec::with_capacity(seeds.len());
        for &(_, k, sx, sy) in &seeds {
            let mut best = (f64::INFINITY, k, sx * scale, sy * scale);
            for kk in k.saturating_sub(1)..=(k + 1).min(offsets.len() - 1) {
                let query = query_at(kk, f);
                for dy in sy * scale - scale..=sy * scale + scale {
                    for dx in sx * scale - scale..=sx * scale + scale {
                        if !in_window(dx, dy, rf, coarse.theta, params) {
                            continue;
                        }
                        let (score, overlap) = score_at(kind, &view, &query, dx, dy);
                        if overlap >= params.min_overlap && score < best.0 {
                            best = (score, kk, dx, dy);
                        }
                    }
                }
            }
            if best.0.is_finite() {
                next.push(best);
            }
        }
        next.sort_by(|a, b| a.0.total_cmp(&b.0));
        next.truncate((seeds.len() / 2).max(1));
        seeds = next;
        previous = f;
    }
    let Some(&(score, k, dx, dy)) = seeds.first() else {
        return none(surface, "no candidate overlaps the mosaic enough");
    };
    let full = level.at_factor(1, r);
    let (_, overlap) = score_at(kind, &full, &queries[k], dx, dy);
    // Sub-pixel: parabolas through the neighbours in x, y and heading.
    let at = |kk: usize, x: i64, y: i64| {
        let (s, o) = score_at(kind, &full, &queries[kk], x, y);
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
