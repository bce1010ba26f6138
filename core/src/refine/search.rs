//! The steps of [`super::refine`]'s search, each on its own: the candidate grid of a
//! turned window ([`Window`]), the coarse level's score surface ([`score_window`]), the
//! `ratio` confidence ([`ratio_confidence`]), the distinct seeds ([`distinct_seeds`]),
//! the descent through the pyramid ([`descend_pyramid`]: [`descend`], [`merge_basins`])
//! and the sub-pixel fit ([`sub_pixel`]). Candidates are `(heading index, dx, dy)`:
//! shifts of the query in pixels of the level searched (+dx east, +dy south).

use super::query::QueryPatches;
use super::score::score_at;
use super::{RefineLevel, SEED_MARGIN, ScoreSurface, SurfaceSlice};
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::params::{RefineParams, ScoreKind};
use std::collections::HashMap;

/// The search window around a coarse pose: the headings, the coarse level's candidate
/// grid (the bounding box of the window turned by the coarse heading), and how far a
/// heading step moves the query's farthest corner.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Window {
    pub coarse: Pose2,
    pub axial_m: f64,
    pub traverse_m: f64,
    /// Heading offsets from the coarse heading, radians, `rot_step_rad` apart.
    pub offsets: Vec<f64>,
    pub rot_step_rad: f64,
    /// Full-resolution pixel size, metres.
    pub r: f64,
    /// The coarsest factor and its pixel size.
    pub f0: usize,
    pub r0: f64,
    /// Half-sizes of the coarse grid, coarse pixels.
    pub half_x: i64,
    pub half_y: i64,
    pub nx: usize,
    pub ny: usize,
    /// Distance of the query's farthest corner from the vehicle, metres.
    pub reach_m: f64,
    /// Coarse headings are every `stride`-th.
    pub stride: usize,
}

impl Window {
    pub fn new(coarse: Pose2, camera: &Camera, params: &RefineParams, r: f64, f0: usize) -> Window {
        let steps = (params.rot_rad / params.rot_step_rad + 1e-9).floor() as i64;
        let offsets: Vec<f64> = (-steps..=steps)
            .map(|k| k as f64 * params.rot_step_rad)
            .collect();
        let r0 = r * f0 as f64;
        let (sin, cos) = coarse.theta.sin_cos();
        let extent = |a: f64, b: f64| (((a + b) / r0 + 1e-9).ceil() as i64).max(0);
        let half_x = extent(params.axial_m * cos.abs(), params.traverse_m * sin.abs());
        let half_y = extent(params.axial_m * sin.abs(), params.traverse_m * cos.abs());
        let reach_m = {
            let v = camera.vehicle_from_camera;
            let (hx, hy) = (params.query_width_m / 2.0, params.query_height_m / 2.0);
            (v.x.abs() + hx).hypot(v.y.abs() + hy)
        };
        // As many coarse headings as keep the far corner within half a coarse pixel of
        // one of them.
        let stride = if f0 == 1 {
            1
        } else {
            ((0.5 * r0 / (reach_m * params.rot_step_rad).max(1e-9)).floor() as usize).clamp(1, 8)
        };
        Window {
            coarse,
            axial_m: params.axial_m,
            traverse_m: params.traverse_m,
            offsets,
            rot_step_rad: params.rot_step_rad,
            r,
            f0,
            r0,
            half_x,
            half_y,
            nx: (2 * half_x + 1) as usize,
            ny: (2 * half_y + 1) as usize,
            reach_m,
            stride,
        }
    }

    /// Whether a shift of `(dx, dy)` pixels of size `rf` stays inside the window (in
    /// the coarse pose's axial and traverse axes).
    pub fn contains(&self, dx: i64, dy: i64, rf: f64) -> bool {
        // World displacement of a shift: +dx is +x, +dy is -y.
        let (ex, ey) = (dx as f64 * rf, -(dy as f64) * rf);
        let (s, c) = self.coarse.theta.sin_cos();
        let axial = ex * c + ey * s;
        let traverse = -ex * s + ey * c;
        axial.abs() <= self.axial_m + 1e-9 && traverse.abs() <= self.traverse_m + 1e-9
    }

    /// The last heading index.
    pub fn last(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// The candidate of a coarse grid cell `(slice heading k, ix, iy)`.
    fn candidate(&self, k: usize, ix: usize, iy: usize) -> (usize, i64, i64) {
        (k, ix as i64 - self.half_x, iy as i64 - self.half_y)
    }
}

/// One scored cell of the coarse surface: `(score, slice, ix, iy)`.
pub(super) type Cell = (f64, usize, usize, usize);

/// Indices of `n` headings taken every `stride`-th from the centre, both ends included:
/// the headings scored on the coarsest level.
pub(super) fn heading_set(n: usize, stride: usize) -> Vec<usize> {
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

/// Scores the whole window on the coarsest level at the coarse headings: the score
/// surface (NaN where a candidate is outside the window or overlaps too little) and
/// the scored cells, best first.
pub(super) fn score_window(
    level: &RefineLevel,
    window: &Window,
    patches: &mut QueryPatches,
    params: &RefineParams,
) -> (ScoreSurface, Vec<Cell>) {
    let view0 = level.at_factor(window.f0, window.r);
    let (nx, ny) = (window.nx, window.ny);
    let mut slices = Vec::new();
    let mut cells: Vec<Cell> = Vec::new();
    for k in heading_set(window.offsets.len(), window.stride) {
        let query = patches.get(k, window.f0);
        let slice = slices.len();
        let mut scores = vec![f32::NAN; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let (_, dx, dy) = window.candidate(k, ix, iy);
                if !window.contains(dx, dy, window.r0) {
                    continue;
                }
                let (score, overlap) = score_at(params.score, &view0, &query, dx, dy);
                if overlap >= params.min_overlap && score.is_finite() {
                    scores[iy * nx + ix] = score as f32;
                    cells.push((score, slice, ix, iy));
                }
            }
        }
        slices.push(SurfaceSlice {
            heading_offset_rad: window.offsets[k],
            scores,
        });
    }
    let cells = best_first(cells);
    let surface = ScoreSurface {
        stride: window.f0,
        half_x: window.half_x * window.f0 as i64,
        half_y: window.half_y * window.f0 as i64,
        nx,
        ny,
        slices,
        best: None,
        runner_up: None,
    };
    (surface, cells)
}

/// `cells` sorted by score, best first, ties in the order given: a stable sort by
/// [`f64::total_cmp`], done as an unstable sort of integer keys (the same order,
/// several times faster on a window's thousands of cells).
fn best_first(cells: Vec<Cell>) -> Vec<Cell> {
    // `total_cmp`'s own key: the bits as a signed integer, the negatives' magnitude
    // bits flipped.
    let key = |x: f64| {
        let bits = x.to_bits() as i64;
        bits ^ (((bits >> 63) as u64) >> 1) as i64
    };
    let mut order: Vec<(i64, u32)> = cells
        .iter()
        .enumerate()
        .map(|(i, c)| (key(c.0), i as u32))
        .collect();
    order.sort_unstable();
    order.iter().map(|&(_, i)| cells[i as usize]).collect()
}

/// The `ratio` confidence of a sorted surface: `1 - best / alt`, `alt` the best score
/// further than `exclusion_m` (and one and a half coarse pixels) from the best.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Ratio {
    /// `(slice, ix, iy)` of the best and the runner-up cells.
    pub best: (usize, usize, usize),
    pub runner_up: Option<(usize, usize, usize)>,
    pub alt_score: f64,
    pub confidence: f64,
}

/// See [`Ratio`]; None when no cell was scored. `cells` must be sorted best first.
pub(super) fn ratio_confidence(cells: &[Cell], exclusion_m: f64, r0: f64) -> Option<Ratio> {
    let first = cells.first()?;
    let best = (first.1, first.2, first.3);
    let apart_m = |c: &Cell| {
        ((c.2 as f64 - best.1 as f64).powi(2) + (c.3 as f64 - best.2 as f64).powi(2)).sqrt() * r0
    };
    let alt = cells
        .iter()
        .find(|c| apart_m(c) > exclusion_m.max(r0 * 1.5));
    let alt_score = alt.map(|c| c.0).unwrap_or(f64::INFINITY);
    let confidence = if alt_score.is_finite() && alt_score > 0.0 {
        (1.0 - first.0 / alt_score).max(0.0)
    } else {
        0.0
    };
    Some(Ratio {
        best,
        runner_up: alt.map(|c| (c.1, c.2, c.3)),
        alt_score,
        confidence,
    })
}

/// A candidate with its score: `(score, heading index, dx, dy)`.
pub(super) type Candidate = (f64, usize, i64, i64);

/// Up to `keep` of the best cells as candidates, each more than a pixel or a coarse
/// heading stride from every better one. `cells` must be sorted best first and name
/// slices of `heading_set(window.offsets.len(), window.stride)`.
pub(super) fn distinct_seeds(cells: &[Cell], window: &Window, keep: usize) -> Vec<Candidate> {
    let headings = heading_set(window.offsets.len(), window.stride);
    let mut seeds: Vec<Candidate> = Vec::new();
    for c in cells {
        if seeds.len() >= keep {
            break;
        }
        let Some(&k) = headings.get(c.1) else {
            continue;
        };
        let (k, dx, dy) = window.candidate(k, c.2, c.3);
        if seeds.iter().all(|s| {
            s.1.abs_diff(k) > window.stride || (s.2 - dx).abs() > 1 || (s.3 - dy).abs() > 1
        }) {
            seeds.push((c.0, k, dx, dy));
        }
    }
    seeds
}

/// Raw `(score, overlap)` of candidates at any factor, computed once each and shared by
/// the descent and the sub-pixel fit.
pub(super) struct Scores<'a, 'p> {
    level: &'a RefineLevel,
    patches: &'a mut QueryPatches<'p>,
    kind: ScoreKind,
    min_overlap: f64,
    raw: HashMap<(usize, usize, i64, i64), (f64, f64)>,
}

impl<'a, 'p> Scores<'a, 'p> {
    pub fn new(
        level: &'a RefineLevel,
        patches: &'a mut QueryPatches<'p>,
        params: &RefineParams,
    ) -> Self {
        Scores {
            level,
            patches,
            kind: params.score,
            min_overlap: params.min_overlap,
            raw: HashMap::new(),
        }
    }

    /// `(score, overlap)` of candidate `(k, dx, dy)` at factor `f`.
    pub fn raw(&mut self, f: usize, k: usize, dx: i64, dy: i64, r: f64) -> (f64, f64) {
        if let Some(v) = self.raw.get(&(f, k, dx, dy)) {
            return *v;
        }
        let v = score_at(
            self.kind,
            &self.level.at_factor(f, r),
            &self.patches.get(k, f),
            dx,
            dy,
        );
        self.raw.insert((f, k, dx, dy), v);
        v
    }

    /// The score where the overlap is enough, else infinity.
    pub fn overlapping(&mut self, f: usize, k: usize, dx: i64, dy: i64, r: f64) -> f64 {
        let (score, overlap) = self.raw(f, k, dx, dy, r);
        if overlap >= self.min_overlap {
            score
        } else {
            f64::INFINITY
        }
    }
}

/// Moves `at` (heading index, dx, dy) to the best of its neighbours (one pixel, and
/// `turn` heading steps up to index `last`) until none is better than `best`; returns
/// where it stopped and its score.
pub(super) fn descend(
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

/// At full resolution, where each heading costs an exact warp: the position's
/// neighbours at the current heading, then the neighbouring headings at that
/// position, in turn until neither improves.
pub(super) fn descend_full(
    score_of: &mut impl FnMut(usize, i64, i64) -> f64,
    mut at: (usize, i64, i64),
    mut best: f64,
    last: usize,
) -> ((usize, i64, i64), f64) {
    for _ in 0..=2 * last {
        (at, best) = descend(score_of, at, best, 0, last);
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
    (at, best)
}

/// Candidates (sorted best first) that ended in the same basin, within a pixel and a
/// heading step of a better one, are one: the better is kept.
pub(super) fn merge_basins(sorted: Vec<Candidate>) -> Vec<Candidate> {
    let mut distinct: Vec<Candidate> = Vec::with_capacity(sorted.len());
    for c in sorted {
        if distinct
            .iter()
            .all(|d| d.1.abs_diff(c.1) > 1 || (d.2 - c.2).abs() > 1 || (d.3 - c.3).abs() > 1)
        {
            distinct.push(c);
        }
    }
    distinct
}

/// The outcome of the descent: the best full-resolution candidate, and the best one
/// further than the exclusion distance from it (the rival basin), where one was followed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Descent {
    pub best: Candidate,
    pub rival: Option<Candidate>,
}

/// The best of `sorted` candidates (at pixel size `rf`) further than `exclusion_m`
/// from the first.
fn rival_of(sorted: &[Candidate], exclusion_m: f64, rf: f64) -> Option<Candidate> {
    let first = sorted.first()?;
    sorted.iter().skip(1).copied().find(|c| {
        (((c.2 - first.2).pow(2) + (c.3 - first.3).pow(2)) as f64).sqrt() * rf > exclusion_m
    })
}

/// Follows `seeds` (at the first factor) down the pyramid `factors` to full
/// resolution: at each level every candidate descends from its position scaled to that
/// level, candidates in one basin merge, and unless the surface is `ambiguous` the
/// better half goes on, less those more than `SEED_MARGIN` worse than the best, and
/// with the best rival further than `exclusion_m` from the best (so that the fit's
/// margin over another basin is known at full resolution).
pub(super) fn descend_pyramid(
    scores: &mut Scores,
    window: &Window,
    factors: &[usize],
    mut seeds: Vec<Candidate>,
    ambiguous: bool,
    exclusion_m: f64,
) -> Option<Descent> {
    let last = window.last();
    let r = window.r;
    let mut previous = *factors.first()?;
    for &f in factors.iter().skip(1) {
        let rf = r * f as f64;
        let scale = (previous / f) as i64;
        // Heading moves only where a step turns the far corner by half a pixel or more.
        let turn = (window.reach_m * window.rot_step_rad >= 0.5 * rf) as usize;
        let mut score_of = |k: usize, dx: i64, dy: i64| -> f64 {
            if !window.contains(dx, dy, rf) {
                return f64::INFINITY;
            }
            scores.overlapping(f, k, dx, dy, r)
        };
        let mut next: Vec<Candidate> = Vec::with_capacity(seeds.len());
        for &(_, k, sx, sy) in &seeds {
            let start = (k, sx * scale, sy * scale);
            let best = score_of(start.0, start.1, start.2);
            let (at, best) = if f > 1 {
                descend(&mut score_of, start, best, turn, last)
            } else {
                descend_full(&mut score_of, start, best, last)
            };
            if best.is_finite() {
                next.push((best, at.0, at.1, at.2));
            }
        }
        next.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut next = merge_basins(next);
        if !ambiguous {
            let rival = rival_of(&next, exclusion_m, rf);
            let limit = next.first().map_or(0.0, |b| b.0 * (1.0 + SEED_MARGIN));
            next.retain(|c| c.0 <= limit);
            next.truncate((seeds.len() / 2).max(1));
            if let Some(rival) = rival
                && !next.contains(&rival)
            {
                next.push(rival);
            }
        }
        seeds = next;
        previous = f;
    }
    Some(Descent {
        best: *seeds.first()?,
        rival: rival_of(&seeds, exclusion_m, r),
    })
}

/// Sub-pixel parabola offset of the minimum through three samples, in `[-0.5, 0.5]`
/// (0 where they do not bracket a minimum).
pub(super) fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if !(a.is_finite() && b.is_finite() && c.is_finite()) || d <= 1e-12 {
        return 0.0;
    }
    (0.5 * (a - c) / d).clamp(-0.5, 0.5)
}

/// The best candidate to sub-pixel accuracy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct SubPixel {
    /// Shift in full-resolution pixels (+dx east, +dy south).
    pub dx: f64,
    pub dy: f64,
    /// The heading offset of the whole-step best, and the fraction of a step to add.
    pub heading_offset_rad: f64,
    pub heading_fraction_rad: f64,
    /// The overlap of the whole-pixel best.
    pub overlap: f64,
    /// Second differences of the score at the best: per pixel² in x and y, per heading
    /// step² (0 where a neighbour is missing): how sharply the fit is determined.
    pub curvature: [f64; 3],
}

/// The second difference `a - 2b + c`, 0 where a sample is missing or it is negative.
fn second_difference(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d.is_finite() && d > 0.0 { d } else { 0.0 }
}

/// Parabolas through the full-resolution neighbours of `best` in x, y and heading (not
/// at the ends of the heading range).
pub(super) fn sub_pixel(scores: &mut Scores, window: &Window, best: Candidate) -> SubPixel {
    let (score, k, dx, dy) = best;
    let r = window.r;
    let last = window.last();
    let (_, overlap) = scores.raw(1, k, dx, dy, r);
    let mut at = |kk: usize, x: i64, y: i64| scores.overlapping(1, kk, x, y, r);
    let (xa, xc) = (at(k, dx - 1, dy), at(k, dx + 1, dy));
    let (ya, yc) = (at(k, dx, dy - 1), at(k, dx, dy + 1));
    let fx = parabola(xa, score, xc);
    let fy = parabola(ya, score, yc);
    let (fk, ck) = if k > 0 && k < last {
        let (ka, kc) = (at(k - 1, dx, dy), at(k + 1, dx, dy));
        (parabola(ka, score, kc), second_difference(ka, score, kc))
    } else {
        (0.0, 0.0)
    };
    SubPixel {
        curvature: [
            second_difference(xa, score, xc),
            second_difference(ya, score, yc),
            ck,
        ],
        dx: dx as f64 + fx,
        dy: dy as f64 + fy,
        heading_offset_rad: window.offsets.get(k).copied().unwrap_or(0.0),
        heading_fraction_rad: fk * window.rot_step_rad,
        overlap,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Lens};

    fn camera() -> Camera {
        Camera {
            id: "c".into(),
            intrinsics: Intrinsics::new(
                640,
                480,
                300.0,
                300.0,
                319.5,
                239.5,
                Lens::Pinhole([0.0; 5]),
            ),
            vehicle_from_camera: Pose2::new(0.4, 0.0, 0.0),
            ceiling_distance_m: 2.5,
        }
    }

    #[test]
    fn the_window_grid_covers_the_turned_rectangle_and_nothing_outside_it() {
        let params = RefineParams::default();
        for theta in [0.0, 0.4, std::f64::consts::FRAC_PI_4, 2.0] {
            let w = Window::new(Pose2::new(3.0, 1.0, theta), &camera(), &params, 0.01, 8);
            assert_eq!(w.offsets.len(), 13);
            assert_eq!(
                (w.nx, w.ny),
                (2 * w.half_x as usize + 1, 2 * w.half_y as usize + 1)
            );
            // The window's corners (along ± axial, ± traverse) are inside the grid.
            let (s, c) = theta.sin_cos();
            for (a, t) in [(1.0, 0.5), (1.0, -0.5), (-1.0, 0.5), (-1.0, -0.5)] {
                let (ex, ey) = (a * c - t * s, a * s + t * c);
                let (dx, dy) = ((ex / w.r0).round() as i64, (-ey / w.r0).round() as i64);
                assert!(
                    dx.abs() <= w.half_x && dy.abs() <= w.half_y,
                    "{theta}: {dx},{dy}"
                );
            }
            // A shift 1.2 m along the heading is outside; 0.9 m is inside.
            let along = |m: f64| {
                (
                    (m * c / w.r0).round() as i64,
                    (-m * s / w.r0).round() as i64,
                )
            };
            let (dx, dy) = along(0.9);
            assert!(w.contains(dx, dy, w.r0));
            let (dx, dy) = along(1.2);
            assert!(!w.contains(dx, dy, w.r0));
        }
    }

    #[test]
    fn cells_are_sorted_as_a_stable_sort_by_score_sorts_them() {
        let mut rng = crate::rng::Rng::new(5);
        // Few distinct scores, so that ties abound; negative ones and zeros too.
        let cells: Vec<Cell> = (0..500)
            .map(|i| {
                let score = (rng.next_u64() % 9) as f64 * 0.25 - 0.5;
                let score = if i % 50 == 0 { -0.0 } else { score };
                (score, i % 3, i, i / 7)
            })
            .collect();
        let mut stable = cells.clone();
        stable.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(best_first(cells), stable);
    }

    #[test]
    fn coarse_headings_are_strided_from_the_centre_with_both_ends() {
        assert_eq!(heading_set(13, 3), vec![0, 3, 6, 9, 12]);
        assert_eq!(heading_set(13, 4), vec![0, 2, 6, 10, 12]);
        assert_eq!(heading_set(13, 1), (0..13).collect::<Vec<_>>());
        assert_eq!(heading_set(1, 5), vec![0]);
        assert!(heading_set(0, 2).is_empty());
    }

    #[test]
    fn the_ratio_compares_the_best_with_the_best_far_enough_from_it() {
        // Sorted cells: the second is a neighbour of the best (not a runner-up).
        let cells: Vec<Cell> = vec![(1.0, 0, 10, 10), (1.1, 0, 11, 10), (2.0, 0, 20, 10)];
        let r = ratio_confidence(&cells, 0.1, 0.08).unwrap();
        assert_eq!(r.best, (0, 10, 10));
        assert_eq!(r.runner_up, Some((0, 20, 10)));
        assert!((r.confidence - 0.5).abs() < 1e-12);
        // Alone in the window: no runner-up, no confidence.
        let r = ratio_confidence(&cells[..2], 0.1, 0.08).unwrap();
        assert_eq!((r.runner_up, r.confidence), (None, 0.0));
        assert!(ratio_confidence(&[], 0.1, 0.08).is_none());
    }

    #[test]
    fn seeds_are_distinct_and_at_most_keep() {
        let params = RefineParams::default();
        let w = Window::new(Pose2::IDENTITY, &camera(), &params, 0.01, 8);
        let headings = heading_set(w.offsets.len(), w.stride);
        let centre = (w.half_x as usize, w.half_y as usize);
        let cells: Vec<Cell> = vec![
            (1.0, 1, centre.0, centre.1),
            (1.1, 1, centre.0 + 1, centre.1),
            (1.2, 1, centre.0 + 5, centre.1),
            (1.3, 1, centre.0 + 9, centre.1),
        ];
        let seeds = distinct_seeds(&cells, &w, 2);
        assert_eq!(seeds.len(), 2);
        assert_eq!(seeds[0], (1.0, headings[1], 0, 0));
        assert_eq!(seeds[1], (1.2, headings[1], 5, 0));
    }

    #[test]
    fn descent_finds_the_minimum_of_a_bowl() {
        let bowl = |k: usize, dx: i64, dy: i64| {
            ((dx - 7).pow(2) + (dy + 3).pow(2)) as f64 + (k as f64 - 4.0).powi(2)
        };
        let mut f = bowl;
        let (at, best) = descend(&mut f, (0, 0, 0), bowl(0, 0, 0), 1, 12);
        assert_eq!((at, best), ((4, 7, -3), 0.0));
        // Position and heading in turn reach it too.
        let (at, best) = descend_full(&mut f, (0, 0, 0), bowl(0, 0, 0), 12);
        assert_eq!((at, best), ((4, 7, -3), 0.0));
        // Without heading moves the heading stays.
        let (at, _) = descend(&mut f, (0, 0, 0), bowl(0, 0, 0), 0, 12);
        assert_eq!(at, (0, 7, -3));
    }

    #[test]
    fn candidates_in_one_basin_merge_into_the_best() {
        let merged = merge_basins(vec![
            (1.0, 5, 10, 10),
            (1.5, 6, 11, 9),
            (2.0, 5, 13, 10),
            (2.5, 8, 10, 10),
        ]);
        assert_eq!(
            merged,
            vec![(1.0, 5, 10, 10), (2.0, 5, 13, 10), (2.5, 8, 10, 10)]
        );
    }

    #[test]
    fn parabolas_find_the_sub_pixel_minimum() {
        // Samples of (x - 0.3)² at -1, 0, 1.
        let f = |x: f64| (x - 0.3).powi(2);
        assert!((parabola(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-12);
        // Not a minimum, or not finite: no offset.
        assert_eq!(parabola(1.0, 2.0, 1.0), 0.0);
        assert_eq!(parabola(f64::INFINITY, 0.0, 1.0), 0.0);
        // Clamped to half a pixel.
        assert_eq!(parabola(0.0, 0.0, 10.0), -0.5);
    }
}
