//! The back's relief estimated from the overlap of frames, with the frames' relative
//! poses (spec §4.3.1). Two frames projected onto the nominal plane disagree where the
//! back is not on it: a point `z` above the plane appears displaced by `(c_j - c_i) z /
//! h` between cameras at `c_i` and `c_j`, `h` below the plane (plane plus parallax). Each
//! overlapping pair is compared window by window on a grid of cells (Lucas–Kanade, a
//! translation per window), and one least-squares problem, robust and smooth, gives the
//! height of every cell together with each pair's rigid misalignment; the misalignment
//! corrects the pair's relative pose, which the pose solve takes as its edge. Rounds from
//! coarse to fine pixels repeat this with the frames projected onto the back found so
//! far.

mod solve;
mod windows;

use super::{Pair, Registration};
use crate::geometry::Pose2;
use crate::relief::Relief;
use crate::survey::{Role, Survey};
use rayon::prelude::*;
use solve::{pair_edges, solve_level};
use std::sync::atomic::{AtomicBool, Ordering};
use windows::{PairWindows, measure_pair, prepare_frames};

/// The rounds' pixel sizes, as multiples of the finest (1 cm), and their cells, as
/// multiples of `relief.cell_m`: the coarse rounds take parallax of decimetres within a
/// window's reach on a coarse grid, the fine one the detail.
const ROUNDS: [(f64, f64); 3] = [(4.0, 4.0), (2.0, 2.0), (2.0, 1.0)];

/// The finest round's pixel, metres.
const FINEST_PX_M: f64 = 0.01;

/// The most cells a level's grid may have (a 10 cm grid over 4 km²).
const MAX_CELLS: usize = 400_000_000;

/// Secant steps of each region's scale (see [`fit_scales`]).
const SCALE_STEPS: usize = 4;

/// The edges' sigmas are multiplied by this in the solves that fit their scales: held
/// that loosely, a span's length between two anchors is the anchors' (and the
/// odometry's), not the edges' own (3 and 30 did worse on the rock surveys with a
/// slipping wheel).
const SCALE_SOFTENING: f64 = 10.0;

/// Each region's scale of its edges (an edge is in its `from` frame's region,
/// `region_of`) at which the solve keeps their lengths: the root of [`scale_misfit`] by
/// secant steps from 1, where each misfit takes a solve.
fn fit_scales(
    edges: &[Registration],
    regions: usize,
    region_of: &[usize],
    resolve: &dyn Fn(&[Registration]) -> Vec<Option<Pose2>>,
) -> Vec<f64> {
    let misfits = |scales: &[f64]| -> Vec<Option<f64>> {
        let scaled: Vec<Registration> = edges
            .iter()
            .map(|e| {
                let mut e = *e;
                let k = scales[region_of[e.pair.from]];
                e.from_from_to.x *= k;
                e.from_from_to.y *= k;
                e
            })
            .collect();
        let solved = resolve(&scaled);
        (0..regions)
            .map(|region| scale_misfit(&scaled, &solved, &|e| region_of[e.pair.from] == region))
            .collect()
    };
    let mut previous: Vec<f64> = vec![1.0; regions];
    let m_previous = misfits(&previous);
    let mut m_prev: Vec<f64> = m_previous.iter().map(|m| m.unwrap_or(0.0)).collect();
    // The first step takes the misfit as it stands.
    let mut current: Vec<f64> = previous
        .iter()
        .zip(&m_prev)
        .map(|(s, m)| s * (1.0 + m))
        .collect();
    for _ in 0..SCALE_STEPS {
        let m_now: Vec<f64> = misfits(&current).iter().map(|m| m.unwrap_or(0.0)).collect();
        let mut next = current.clone();
        let mut moved = false;
        for region in 0..regions {
            let (ds, dm) = (
                current[region] - previous[region],
                m_now[region] - m_prev[region],
            );
            if m_now[region].abs() < 1e-7 || ds == 0.0 || dm == 0.0 {
                continue;
            }
            // Within ±2 % of the start: a scale beyond that is not the back's depth.
            next[region] = (current[region] - m_now[region] * ds / dm).clamp(0.98, 1.02);
            moved = true;
        }
        if !moved {
            break;
        }
        previous = current;
        m_prev = m_now;
        current = next;
    }
    current
}

/// The scale the solve gives a region's edges against their own: the weighted
/// least-squares `ε` of `solved length = (1 + ε) edge length` over the edges `mine`
/// picks, with the poses `solved` from them; `None` without such an edge.
fn scale_misfit(
    edges: &[Registration],
    solved: &[Option<Pose2>],
    mine: &dyn Fn(&Registration) -> bool,
) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for e in edges.iter().filter(|e| mine(e)) {
        let (Some(Some(a)), Some(Some(b))) = (solved.get(e.pair.from), solved.get(e.pair.to))
        else {
            continue;
        };
        let d = a.inverse() * *b;
        let w = 1.0 / (e.sigma_m * e.sigma_m);
        let (ex, ey) = (e.from_from_to.x, e.from_from_to.y);
        num += w * (d.x * ex + d.y * ey - (ex * ex + ey * ey));
        den += w * (ex * ex + ey * ey);
    }
    (den > 0.0).then(|| num / den)
}

/// Each frame's scale region: a level's frames in time order, split at its anchored
/// frames, a region's span from one anchor to the next (the frames before a level's
/// first anchor and after its last join their neighbouring region), and each region's
/// level. A level with fewer than two anchored frames is one region.
fn scale_regions(survey: &Survey, level_of: &[usize], levels: usize) -> (Vec<usize>, Vec<usize>) {
    let anchored: std::collections::HashSet<&str> =
        survey.anchors.iter().map(|a| a.frame_id.as_str()).collect();
    let mut region_of = vec![0; survey.frames.len()];
    let mut region_level = Vec::new();
    for level in 0..levels {
        let mut order: Vec<usize> = (0..survey.frames.len())
            .filter(|&i| level_of[i] == level && survey.frames[i].role == Role::Reference)
            .collect();
        order.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
        let anchors: Vec<usize> = order
            .iter()
            .enumerate()
            .filter(|(_, i)| anchored.contains(survey.frames[**i].frame_id.as_str()))
            .map(|(k, _)| k)
            .collect();
        let first = region_level.len();
        let spans = anchors.len().saturating_sub(1).max(1);
        for _ in 0..spans {
            region_level.push(level);
        }
        // The span a frame is in: the anchors at or before it, less one, within 0..spans.
        let mut before = 0;
        for (k, &i) in order.iter().enumerate() {
            if anchors.get(before) == Some(&k) {
                before += 1;
            }
            region_of[i] = first + before.saturating_sub(1).min(spans - 1);
        }
    }
    // Frames of no level's reference order keep region 0: no edge starts there.
    (region_of, region_level)
}

/// The cameras' distance to a level's nominal plane (the first reference frame's).
fn level_ceiling_distance(survey: &Survey, level_of: &[usize], level: usize) -> f64 {
    survey
        .frames
        .iter()
        .zip(level_of)
        .find(|(f, l)| **l == level && f.role == Role::Reference)
        .and_then(|(f, _)| survey.manifest.cameras.get(f.camera))
        .map_or(0.0, |c| c.ceiling_distance_m)
}

/// What [`estimate`] found.
#[derive(Clone, Debug, Default)]
pub struct ReliefEstimate {
    /// Per level of `survey.levels()`, its relief (`None`: no overlap to estimate it
    /// from).
    pub levels: Vec<Option<Relief>>,
    /// Each pair's relative pose seen on the back, in the form of a registration.
    pub edges: Vec<Registration>,
    /// Windows compared in the last round.
    pub windows: usize,
    pub seconds: f64,
    /// Levels whose relief is the plane within its noise (deviation below
    /// [`PLANE_WITHIN_M`]): their heights are dropped and their edges left to the
    /// registrations on the plane.
    pub plane_levels: usize,
    /// Each estimated level's robust deviation of its heights, metres (see
    /// [`robust_deviation_m`]), the levels kept on the plane among them.
    pub deviations_m: Vec<f64>,
}

/// A level whose estimated heights deviate less than this (metres, robustly: see
/// [`robust_deviation_m`]) is the plane
/// within the estimate's noise: on a flat back the heights deviate by 1.5 mm under
/// photographed ceilings and by 3.1–3.3 mm under the simulator's procedural one (whose
/// cables and lamp move with the camera), and there the registrations on the plane are
/// more exact than the pairs' poses on it.
pub const PLANE_WITHIN_M: f64 = 0.006;

/// The relief of every level, and the pairs' relative poses on it, from the frames at
/// `world_from_vehicle` and their `pairs` (overlapping frames of one level). Each round
/// projects the frames onto the back of the round before, at the poses `resolve` solves
/// from the edges of the round before (the pose solve with these in place of the
/// plane's registrations); the grid's cells are `relief.cell_m`.
pub fn estimate(
    survey: &Survey,
    world_from_vehicle: &[Option<Pose2>],
    pairs: &[Pair],
    params: &crate::params::Params,
    resolve: &dyn Fn(&[Registration]) -> Vec<Option<Pose2>>,
    cancel: &AtomicBool,
) -> ReliefEstimate {
    let start = std::time::Instant::now();
    let levels = survey.levels();
    let cell_m = params.relief.cell_m;
    let level_of: Vec<usize> = survey
        .frames
        .iter()
        .map(|f| levels.iter().position(|l| *l == f.level).unwrap_or(0))
        .collect();
    let usable = |i: usize| {
        survey.frames.get(i).is_some_and(|f| {
            f.role == Role::Reference
                && !survey.is_skipped(&f.frame_id)
                && !survey.is_excluded(&f.frame_id)
        }) && world_from_vehicle.get(i).copied().flatten().is_some()
    };
    let pairs: Vec<Pair> = pairs
        .iter()
        .copied()
        .filter(|p| usable(p.from) && usable(p.to) && level_of[p.from] == level_of[p.to])
        .collect();
    let mut out = ReliefEstimate {
        levels: vec![None; levels.len()],
        ..Default::default()
    };
    if pairs.is_empty() {
        return out;
    }
    let mut poses = world_from_vehicle.to_vec();
    let grids: Vec<Option<Relief>> = (0..levels.len())
        .map(|level| level_grid(survey, &poses, &level_of, level, cell_m))
        .collect();
    let mut reliefs: Vec<Option<Relief>> = grids.clone();
    let (region_of, region_level) = scale_regions(survey, &level_of, levels.len());
    for &(round, cells) in &ROUNDS {
        if cancel.load(Ordering::Relaxed) {
            return out;
        }
        let px_m = FINEST_PX_M * round;
        // This round's grid, with the heights of the round before.
        reliefs = grids
            .iter()
            .zip(&reliefs)
            .map(|(grid, before)| {
                let grid = grid.as_ref()?;
                let mut r = Relief::covering(grid.cell_m * cells, bbox_of(grid), MAX_CELLS)?;
                for j in 0..r.height {
                    for i in 0..r.width {
                        let centre = r.cell_centre(i, j);
                        r.heights_m[j * r.width + i] =
                            before.as_ref().map_or(0.0, |b| b.height_at(centre)) as f32;
                    }
                }
                Some(r)
            })
            .collect();
        let frames = prepare_frames(survey, &poses, &pairs, &reliefs, &level_of, params, px_m);
        let measured: Vec<PairWindows> = pairs
            .par_iter()
            .enumerate()
            .filter_map(|(k, p)| {
                let level = level_of[p.from];
                let relief = reliefs[level].as_ref()?;
                let (a, b) = (frames.get(&p.from)?, frames.get(&p.to)?);
                Some(measure_pair(k, a, b, relief, px_m))
            })
            .collect();
        out.windows = measured.iter().map(|m| m.windows.len()).sum();
        let mut corrected = poses.clone();
        let mut misfits = std::collections::HashMap::new();
        let frames_of = |k: usize| [pairs[k].from, pairs[k].to];
        for (level, slot) in reliefs.iter_mut().enumerate() {
            let Some(relief) = slot.as_mut() else {
                continue;
            };
            let mine: Vec<&PairWindows> = measured
                .iter()
                .filter(|m| level_of[pairs[m.pair_index].from] == level)
                .collect();
            let solution = solve_level(relief, &mine, &frames_of);
            for (frame, correction) in solution.corrections {
                if let Some(Some(pose)) = corrected.get_mut(frame) {
                    *pose = correction * *pose;
                }
            }
            misfits.extend(solution.misfits);
        }
        // The relative poses seen on this back place the frames for the next round.
        out.edges = pair_edges(&pairs, &corrected, &measured, &misfits);
        // The images fix the motion over the back's depth, not its scale, and a depth
        // wrong by millimetres over tens of metres scales the motion there by a tenth
        // of a percent: the scale of the edges is the one the poses had. The anchors
        // and odometry fix it: each span between two anchors (a level with fewer, the
        // level) has its edges scaled until the solve keeps their lengths (secant steps
        // on the scale), and the back's height with its level's mean scale.
        // The edges held loosely, so that the anchors, not the edges, say how long each
        // span between two of them is.
        let softened = |edges: &[Registration]| {
            let loose: Vec<Registration> = edges
                .iter()
                .map(|e| Registration {
                    sigma_m: e.sigma_m * SCALE_SOFTENING,
                    sigma_across_m: e.sigma_across_m * SCALE_SOFTENING,
                    sigma_rad: e.sigma_rad * SCALE_SOFTENING,
                    ..*e
                })
                .collect();
            resolve(&loose)
        };
        let region_scales = fit_scales(&out.edges, region_level.len(), &region_of, &softened);
        for e in out.edges.iter_mut() {
            let k = region_scales[region_of[e.pair.from]];
            e.from_from_to.x *= k;
            e.from_from_to.y *= k;
        }
        // The heights take their level's mean scale over its edges.
        let mut scales = vec![(0.0, 0.0); levels.len()];
        for e in &out.edges {
            let r = region_of[e.pair.from];
            let (sum, n) = &mut scales[region_level[r]];
            *sum += region_scales[r];
            *n += 1.0;
        }
        let scales: Vec<f64> = scales
            .iter()
            .map(|&(sum, n)| if n > 0.0 { sum / n } else { 1.0 })
            .collect();
        for (level, &scale) in scales.iter().enumerate() {
            if let Some(relief) = reliefs[level].as_mut() {
                let h = level_ceiling_distance(survey, &level_of, level);
                for z in relief.heights_m.iter_mut().filter(|z| z.is_finite()) {
                    *z = ((*z as f64 + h) * scale - h) as f32;
                }
            }
        }
        poses = resolve(&out.edges);
    }
    for (level, slot) in reliefs.iter_mut().enumerate() {
        let deviation = slot.as_ref().map_or(0.0, robust_deviation_m);
        if slot.is_some() {
            out.deviations_m.push(deviation);
        }
        if slot.is_some() && deviation < PLANE_WITHIN_M {
            *slot = None;
            out.plane_levels += 1;
            out.edges.retain(|e| level_of[e.pair.from] != level);
        }
    }
    out.levels = reliefs;
    out.seconds = start.elapsed().as_secs_f64();
    out
}

/// The robust deviation of a relief's estimated heights, metres: 1.4826 times their
/// median distance from their median (the standard deviation where they are normal;
/// the few cells a featureless patch leaves wild do not count).
pub fn robust_deviation_m(relief: &Relief) -> f64 {
    let mut heights: Vec<f64> = relief.estimated_heights().collect();
    if heights.is_empty() {
        return 0.0;
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let m = median(&mut heights);
    let mut spread: Vec<f64> = heights.iter().map(|z| (z - m).abs()).collect();
    1.4826 * median(&mut spread)
}

/// A grid's world box `[x_min, y_min, x_max, y_max]`.
fn bbox_of(r: &Relief) -> [f64; 4] {
    let (x0, y1) = r.origin();
    [
        x0,
        y1 - r.height as f64 * r.cell_m,
        x0 + r.width as f64 * r.cell_m,
        y1,
    ]
}

/// The grid over everything the level's frames see, every cell at the plane.
fn level_grid(
    survey: &Survey,
    poses: &[Option<Pose2>],
    level_of: &[usize],
    level: usize,
    cell_m: f64,
) -> Option<Relief> {
    let mut bbox = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
    for (i, f) in survey.frames.iter().enumerate() {
        if level_of[i] != level || f.role != Role::Reference {
            continue;
        }
        let (Some(Some(pose)), Some(camera)) =
            (poses.get(i), survey.manifest.cameras.get(f.camera))
        else {
            continue;
        };
        let c = *pose * camera.vehicle_from_camera;
        let reach = 3.0 * camera.ceiling_distance_m;
        bbox = [
            bbox[0].min(c.x - reach),
            bbox[1].min(c.y - reach),
            bbox[2].max(c.x + reach),
            bbox[3].max(c.y + reach),
        ];
    }
    let mut relief = Relief::covering(cell_m, bbox, MAX_CELLS)?;
    relief.heights_m.fill(0.0);
    Some(relief)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::survey::{Anchor, AnchorPose, Frame, SurveyData};

    fn drive(anchored: &[usize]) -> Survey {
        let frames: Vec<Frame> = (0..10)
            .map(|k| {
                Frame::odometry_only(format!("r{k}"), k as f64, Pose2::new(k as f64, 0.0, 0.0))
            })
            .collect();
        let anchors = anchored
            .iter()
            .map(|&k| Anchor {
                frame_id: format!("r{k}"),
                pose: AnchorPose {
                    x: k as f64,
                    y: 0.0,
                    theta: None,
                },
                sigma: None,
            })
            .collect();
        Survey {
            root: std::path::PathBuf::new(),
            data: SurveyData {
                frames,
                anchors,
                ..Default::default()
            },
            skipped: Vec::new(),
            decoded: Default::default(),
            warnings: Vec::new(),
        }
    }

    #[test]
    fn a_level_s_scale_regions_span_from_one_anchor_to_the_next() {
        let level_of = vec![0; 10];
        // Anchors at 2, 5 and 8: the frames before 2 join the first span, those after 8
        // the last.
        let (region_of, region_level) = scale_regions(&drive(&[8, 2, 5]), &level_of, 1);
        assert_eq!(region_of, [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]);
        assert_eq!(region_level, [0, 0]);
        // One anchor, or none: the level is one region.
        for anchored in [&[4][..], &[]] {
            let (region_of, region_level) = scale_regions(&drive(anchored), &level_of, 1);
            assert_eq!(region_of, [0; 10]);
            assert_eq!(region_level, [0]);
        }
    }
}
