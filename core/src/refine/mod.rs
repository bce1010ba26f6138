//! Refinement of a query frame's coarse pose against its level's mosaic (spec §4.4):
//! candidates over the axial × traverse × heading window around the coarse pose are
//! scored by `refine.score` (`paper_sad` by default) with the minimum-overlap rule.
//!
//! Search: the whole window on the coarsest level of a pyramid (the score surface
//! reported to reviewers, and the confidence `ratio`: `1 - best / alt`, `alt` the lowest
//! score further than `exclusion_m` from the best), then the best candidates descend to
//! full resolution and the winner is refined to sub-pixel accuracy by parabola fits
//! ([`refine`]). [`SearchOptions::exhaustive`] scores every candidate at full resolution.

mod back;
mod confidence;
mod query;
mod rotate;
mod score;
mod search;

pub use confidence::FitFeatures;

pub use score::ScoreKind;

use crate::camera::Camera;
use crate::geometry::{Pose2, wrap_angle};
use crate::imageio::GrayImage;
use crate::params::{ConfidenceKind, MosaicParams, RefineParams};
use crate::preprocess::PreparedFrame;
use query::QueryPatches;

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
    /// Every weight of `wv` is below 2^15, so the vector SAD may multiply them as
    /// signed 16-bit numbers (pairs summed in one instruction; the same sums).
    pub narrow: bool,
}

/// Whether every weight is below 2^15 ([`MosaicView::narrow`]).
fn narrow(wv: &[u16]) -> bool {
    wv.iter().fold(0u16, |m, &w| m | w) < 1 << 15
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
    /// The `no_match` masks whose pixels are invalid for matching (see
    /// [`RefineMap::with_no_match`]).
    pub no_match: Vec<crate::survey::Mask>,
    /// The map's calibration of its gate (`gate` in `map.json`), whose model every
    /// level's refinements use; None: the shipped model.
    pub gate: Option<crate::gate::GateCalibration>,
}

/// One level's layers and its place in the global pixel grid.
#[derive(Clone, Debug)]
pub struct RefineLevel {
    pub level: Option<String>,
    pub c0: i64,
    pub q0: i64,
    pub layers: crate::map::LevelLayers,
    /// The model the calibrated confidence reads (the map's gate, or the shipped one).
    pub model: crate::gate::ConfidenceModel,
    /// The back's relief the mosaic was projected onto, where the map has one: each
    /// refined query is placed again on it ([`back`]).
    pub relief: Option<std::sync::Arc<crate::relief::Relief>>,
    /// Coarser copies (factors 2, 4, 8), built on first use.
    pyramid: std::sync::OnceLock<Vec<Coarse>>,
    /// `W` where `V`, else 0, at full resolution, built on first use.
    weights: std::sync::OnceLock<(Vec<u16>, bool)>,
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
    narrow: bool,
}

/// Below the full resolution, candidates scoring more than this fraction above the
/// level's best are not followed further (unless the surface is ambiguous).
const SEED_MARGIN: f64 = 0.1;

/// With the calibrated confidence, a coarse surface whose ratio is below this is
/// ambiguous from the first look (the ratio's own default threshold).
const RATIO_AMBIGUOUS: f64 = 0.1;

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
            .collect::<Vec<u16>>();
        Coarse {
            narrow: narrow(&wv),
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
            narrow: self.narrow,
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
            rect: crate::grid::PixelRect {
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
            let mut refine_level = RefineLevel::new(
                level.level.clone(),
                (level.x_min / level.resolution_m).round() as i64,
                (-level.y_max / level.resolution_m).round() as i64,
                map.read_layers(level)?,
            );
            refine_level.relief = map.read_relief(level)?.map(std::sync::Arc::new);
            levels.push(refine_level);
        }
        Ok(RefineMap {
            resolution_m,
            levels,
            no_match: Vec::new(),
            gate: None,
        }
        .with_gate(map.manifest.gate.clone()))
    }

    /// The map with `gate`'s model on every level (None: the shipped model).
    pub fn with_gate(mut self, gate: Option<crate::gate::GateCalibration>) -> RefineMap {
        let model = gate.as_ref().map(|g| g.model).unwrap_or_default();
        for level in &mut self.levels {
            level.model = model;
        }
        self.gate = gate;
        self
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
            let mut level = RefineLevel::new(
                mosaic.level.clone(),
                b.c0,
                b.q0,
                crate::map::LevelLayers {
                    width: b.width,
                    height: b.height,
                    m,
                    v: v.iter().map(|&x| (x != 0) as u8).collect(),
                    w,
                },
            );
            level.relief = mosaic.relief.clone();
            levels.push(level);
        }
        Ok(RefineMap {
            resolution_m,
            levels,
            no_match: Vec::new(),
            gate: None,
        })
    }

    /// The map with the pixels inside `no_match` masks invalid for matching (the
    /// mosaic itself keeps them): `None` when the map already has exactly these masks
    /// applied, or none of `masks` is a `no_match` one (masks once applied stay: a map
    /// without them is the one built or read again).
    pub fn with_no_match(&self, masks: &[crate::survey::Mask]) -> Option<RefineMap> {
        use crate::survey::MaskKind;
        let wanted: Vec<crate::survey::Mask> = masks
            .iter()
            .filter(|m| m.kind == MaskKind::NoMatch)
            .cloned()
            .collect();
        if wanted.is_empty() || wanted == self.no_match {
            return None;
        }
        let mut out = self.clone();
        out.no_match = wanted;
        for level in &mut out.levels {
            let (w, h) = (level.layers.width as usize, level.layers.height as usize);
            let v = &mut level.layers.v;
            crate::survey::curation::for_pixels_inside(
                crate::survey::curation::masks_on(
                    &out.no_match,
                    MaskKind::NoMatch,
                    level.level.as_deref(),
                ),
                self.resolution_m,
                (level.c0, level.q0),
                (w, h),
                |i| {
                    if let Some(x) = v.get_mut(i) {
                        *x = 0;
                    }
                },
            );
            level.pyramid = std::sync::OnceLock::new();
            level.weights = std::sync::OnceLock::new();
        }
        Some(out)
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
            model: crate::gate::ConfidenceModel::SHIPPED,
            relief: None,
            pyramid: std::sync::OnceLock::new(),
            weights: std::sync::OnceLock::new(),
        }
    }

    /// The level at pyramid factor `f` (1, 2, 4 or 8).
    fn at_factor(&self, f: usize, resolution_m: f64) -> MosaicView<'_> {
        if f == 1 {
            let (wv, narrow) = self.weights.get_or_init(|| {
                let wv = valid_weights(&self.layers.v, &self.layers.w);
                let narrow = narrow(&wv);
                (wv, narrow)
            });
            return MosaicView {
                resolution_m,
                c0: self.c0,
                q0: self.q0,
                width: self.layers.width as usize,
                height: self.layers.height as usize,
                m: &self.layers.m,
                v: &self.layers.v,
                wv,
                narrow: *narrow,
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
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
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
    /// How sharp the minimum is: the score's second differences at the best fit, per
    /// full-resolution pixel² in x and y and per heading step² (0 where unknown).
    pub curvature: [f64; 3],
    /// What the confidence was read from.
    pub features: FitFeatures,
    /// Whether the search followed four times as many candidates to full resolution
    /// (the coarse surface was ambiguous, or the first look was unsure).
    pub second_look: bool,
}

impl Refinement {
    /// No refinement: the coarse pose stands, with the reason.
    pub fn not_refined(coarse: Pose2, surface: ScoreSurface, reason: &str) -> Refinement {
        Refinement {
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
            curvature: [0.0; 3],
            features: FitFeatures::default(),
            second_look: false,
        }
    }
}

/// The narrowest window sigmas give, axial and traverse (metres) and heading
/// (radians): a runner-up further than the default `exclusion_m` must fit in it, and
/// the heading search needs a step either side.
pub const SIGMA_WINDOW_MIN: [f64; 3] = [0.15, 0.15, 0.0175];
/// The widest: a coarse pose that is lost by more than this is better found again by a
/// coarse stage than by searching the whole mine.
pub const SIGMA_WINDOW_MAX: [f64; 3] = [10.0, 10.0, std::f64::consts::FRAC_PI_2];

/// The refinement parameters for a coarse pose with known sigmas: the window covers
/// `window_sigmas` of them on each axis (spec §4.4, v2), within [`SIGMA_WINDOW_MIN`]
/// and [`SIGMA_WINDOW_MAX`]; a non-finite sigma leaves that axis' fixed half-width.
pub fn sigma_window(params: &RefineParams, sigma: &crate::survey::CoarseSigma) -> RefineParams {
    let k = params.window_sigmas;
    let half = |sigma: f64, fixed: f64, axis: usize| {
        if sigma.is_finite() && sigma >= 0.0 {
            (k * sigma).clamp(
                SIGMA_WINDOW_MIN[axis].max(if axis == 2 { params.rot_step_rad } else { 0.0 }),
                SIGMA_WINDOW_MAX[axis],
            )
        } else {
            fixed
        }
    };
    RefineParams {
        axial_m: half(sigma.axial_m, params.axial_m, 0),
        traverse_m: half(sigma.traverse_m, params.traverse_m, 1),
        rot_rad: half(sigma.theta_rad, params.rot_rad, 2),
        ..params.clone()
    }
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

/// What a search of the window found: the coarse level's surface, the runner-up's
/// score, the best fit with its features and confidence, and whether it looked twice.
struct Searched {
    surface: ScoreSurface,
    alt_score: f64,
    outcome: (search::Candidate, search::SubPixel, FitFeatures, f64),
    second_look: bool,
}

impl Searched {
    /// The fit's `world_from_vehicle` on the plane.
    fn on_plane(&self, coarse: Pose2, r: f64) -> Pose2 {
        let fit = &self.outcome.1;
        Pose2::new(
            coarse.x + fit.dx * r,
            coarse.y - fit.dy * r,
            wrap_angle(coarse.theta + fit.heading_offset_rad + fit.heading_fraction_rad),
        )
    }
}

/// The whole window scored on the coarsest level and its best candidates followed
/// down the pyramid (see [`refine`]); the surface alone where no candidate overlaps the
/// mosaic enough.
fn search_window(
    level: &RefineLevel,
    window: &search::Window,
    mut patches: QueryPatches<'_>,
    params: &RefineParams,
    factors: &[usize],
    options: SearchOptions,
) -> Result<Searched, Box<ScoreSurface>> {
    // The whole window on the coarsest level: the score surface and the confidence.
    let (mut surface, cells) = search::score_window(level, window, &mut patches, params);
    let Some(ratio) = search::ratio_confidence(&cells, params.exclusion_m, window.r0) else {
        return Err(Box::new(surface));
    };
    surface.best = Some(ratio.best);
    surface.runner_up = ratio.runner_up;

    // The best distinct candidates go down the pyramid. Where the surface is ambiguous
    // the coarse level cannot tell the basins apart, so four times as many are
    // followed, all of them to full resolution: the best fit then is the true minimum
    // of the window, as an exhaustive search would find it.
    // With the calibrated confidence the first look is ambiguous where the ratio is
    // below its own default threshold; where the fit is still unsure after it, a second
    // look follows four times as many candidates, all to full resolution, and the
    // confidence is taken again from what it found.
    let ratio_threshold = match params.confidence {
        ConfidenceKind::Ratio => params.threshold,
        ConfidenceKind::Calibrated => RATIO_AMBIGUOUS,
    };
    let mut scores = search::Scores::new(level, &mut patches, params);
    let mut look = |ambiguous: bool| {
        let keep = options.keep.max(1) * if ambiguous { 4 } else { 1 };
        let seeds = search::distinct_seeds(&cells, window, keep);
        let descent = search::descend_pyramid(
            &mut scores,
            window,
            factors,
            seeds,
            ambiguous,
            params.exclusion_m,
        )?;
        let fit = search::sub_pixel(&mut scores, window, descent.best);
        let features = FitFeatures::of(
            &cells,
            ratio.confidence,
            ratio.alt_score,
            (descent.best.0, descent.rival.map(|c| c.0)),
            fit.overlap,
            fit.curvature,
            window.nx * window.ny * window.offsets.len(),
        );
        let confidence = match params.confidence {
            ConfidenceKind::Ratio => features.ratio,
            ConfidenceKind::Calibrated => features.calibrated_by(&level.model),
        };
        Some((descent.best, fit, features, confidence))
    };
    let first_ambiguous = ratio.confidence < ratio_threshold;
    let Some(mut outcome) = look(first_ambiguous) else {
        return Err(Box::new(surface));
    };
    let mut second_look = false;
    if outcome.3 < params.threshold && !first_ambiguous {
        if let Some(again) = look(true) {
            outcome = again;
        }
        second_look = true;
    }
    Ok(Searched {
        surface,
        alt_score: ratio.alt_score,
        outcome,
        second_look: second_look || first_ambiguous,
    })
}

/// The heights of `relief` over the query's footprint at `coarse`, taken from where
/// they are under the camera at `found`: patches made at the coarse pose and moved by
/// the search onto the found one meet the back's heights there; `None` where the
/// footprint is no box of cells (a pose not finite).
fn shifted_relief(
    relief: &crate::relief::Relief,
    coarse: Pose2,
    found: Pose2,
    camera: &Camera,
    params: &RefineParams,
) -> Option<crate::relief::Relief> {
    // The footprint's reach from the camera, with the window's own reach beside it.
    let reach = 0.5 * params.query_width_m.hypot(params.query_height_m) + 1.0;
    let centre = (coarse * camera.vehicle_from_camera).transform([0.0, 0.0]);
    let bbox = [
        centre[0] - reach,
        centre[1] - reach,
        centre[0] + reach,
        centre[1] + reach,
    ];
    let mut local = crate::relief::Relief::covering(relief.cell_m, bbox, 1 << 20)?;
    // A point of the patch at the coarse pose is, on the found one, `found_from_coarse`
    // of it in the world.
    let world_found_from_coarse = found * coarse.inverse();
    for j in 0..local.height {
        for i in 0..local.width {
            let at = world_found_from_coarse.transform(local.cell_centre(i, j));
            local.heights_m[j * local.width + i] = relief.height_at(at) as f32;
        }
    }
    Some(local)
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
    if !(coarse.is_finite() && r.is_finite() && r > 0.0) {
        return Refinement::not_refined(
            coarse,
            ScoreSurface::default(),
            "the coarse pose or the resolution is not finite",
        );
    }
    let factors: &[usize] = if options.exhaustive { &[1] } else { &FACTORS };
    let window = search::Window::new(coarse, camera, params, r, factors[0]);
    let patches = || {
        QueryPatches::new(
            image,
            camera,
            coarse,
            &window.offsets,
            r,
            mosaic.l_patch,
            params.gamma_q,
            [params.query_width_m, params.query_height_m],
        )
    };
    let mut searched = match search_window(level, &window, patches(), params, factors, options) {
        Ok(searched) => searched,
        Err(surface) => {
            return Refinement::not_refined(
                coarse,
                *surface,
                "no candidate overlaps the mosaic enough",
            );
        }
    };
    // On a map with the back's relief, the query on the plane is displaced by its own
    // parallax, `(p - c) z / h`, centimetres at its edges under a rough back, which
    // blunts the fit: where the gate is unsure of it, the window is searched again with
    // the query projected onto the back, its heights taken where the first search put
    // the camera, and the fit and its confidence are that search's.
    if let Some(relief) = level.relief.as_deref()
        && searched.outcome.3 < params.threshold
        && let Some(shifted) =
            shifted_relief(relief, coarse, searched.on_plane(coarse, r), camera, params)
        && let Ok(again) = search_window(
            level,
            &window,
            patches().on_back(shifted, camera.ceiling_distance_m),
            params,
            factors,
            options,
        )
    {
        searched = again;
    }
    let on_plane = searched.on_plane(coarse, r);
    let Searched {
        surface,
        alt_score,
        outcome,
        second_look,
    } = searched;
    let (best, fit, features, confidence) = outcome;
    // Where the map knows the back's relief, the query's own parallax is taken out.
    let refined = back::on_back(
        level,
        r,
        image,
        camera,
        on_plane,
        [params.query_width_m, params.query_height_m],
        mosaic.l_patch,
        params.gamma_q,
    )
    .unwrap_or(on_plane);
    let applied = confidence >= params.threshold;
    Refinement {
        coarse,
        refined,
        final_pose: if applied { refined } else { coarse },
        applied,
        score: best.0,
        alt_score,
        confidence,
        overlap: fit.overlap,
        curvature: fit.curvature,
        features,
        second_look,
        surface,
        reason: (!applied).then(|| {
            format!(
                "confidence {confidence:.3} below the threshold {:.3}",
                params.threshold
            )
        }),
    }
}
