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

mod across;
mod normal;
mod simd;
mod solve;
mod windows;

use super::{Pair, Registration, ScaleAt, ScaleKnots};
use crate::geometry::Pose2;
use crate::relief::Relief;
use crate::survey::{Role, Survey};
use rayon::prelude::*;
use solve::{pair_edges, solve_level};
use std::sync::atomic::{AtomicBool, Ordering};
use windows::{PairWindows, Tracker, measure_pair, prepare_frames};

/// The rounds' pixel sizes, as multiples of the finest (1 cm), and their cells, as
/// multiples of `relief.cell_m`: the coarse rounds take parallax of decimetres within a
/// window's reach on a coarse grid, the fine one the detail. Fewer windows do not pay:
/// the middle round on 4 cm pixels, or the fine round measuring a quarter of the cells
/// a pair (not half), cost the 40 m rock surveys nothing but put two 200 m surveys' poses
/// at 5.8–8.9 mm RMS from the truth against 4.3 and 7.0 (both: 10.5 and 11.8), for a
/// fifth to a third less time.
const ROUNDS: [(f64, f64); 3] = [(4.0, 4.0), (2.0, 2.0), (2.0, 1.0)];

/// The most windows a round may have for its levels to be solved side by side: a
/// level's solve holds about 220 bytes a window (a 200 m survey's 1.9 million windows
/// side by side took 164 MB more at the peak than one level after the other, for 4 %
/// less time), so the second level adds at most a hundred megabytes or so.
const SIDE_BY_SIDE_WINDOWS: usize = 1_000_000;

/// The finest round's pixel, metres.
const FINEST_PX_M: f64 = 0.01;

/// The most cells a level's grid may have (a 10 cm grid over 4 km²).
const MAX_CELLS: usize = 400_000_000;

/// The prior standard deviation of a scale knot's factor on the edges (see
/// [`ScaleLine`]).
const SCALE_PRIOR_SIGMA: f64 = 0.01;

/// The most distance along a level's path between two scale knots, metres.
const SCALE_KNOT_SPACING_M: f64 = 10.0;

/// The prior standard deviation of the step of the edges' scale from one knot to the
/// next on the back: the heights are right to a few millimetres over a few metres, so
/// the scale changes little along the path, and the odometry does not bend it by its own
/// noise. On the rock surveys (3 cm rows / 10 cm rows, RMS): free, 1.6–2.1 / 1.7–2.4 mm;
/// 0.1 %, 0.8–1.1 / 1.3–2.8; 0.2 %, 0.8–1.1 / 1.2–2.2; 0.3 %, 0.8–1.2 / 1.1–1.8 (and
/// worse on the held-out 3 cm surveys). The registrations on the plane, whose scale is
/// the back's depth, not the heights', take their knots free of each other (held at 1 %
/// a step, the seed 5 surveys' maps under 10 cm were 4.6–5.1 mm RMS where free they are
/// 2.1–2.2 mm).
const SCALE_STEP_SIGMA: f64 = 0.002;

/// The scale the edges on the back take along each level's path: knots at equal
/// distances no more than [`SCALE_KNOT_SPACING_M`] apart along the reference frames in
/// time order, from the first to the last, and the scale linear between two.
struct ScaleLine {
    /// Each frame's place on the knots (fractional knot index), where it is on a level.
    place: Vec<Option<f64>>,
    /// Each level's first and last knot.
    levels: Vec<Option<(usize, usize)>>,
    knots: usize,
}

impl ScaleLine {
    fn new(
        survey: &Survey,
        world_from_vehicle: &[Option<Pose2>],
        level_of: &[usize],
        levels: usize,
        spacing_m: f64,
    ) -> ScaleLine {
        let mut line = ScaleLine {
            place: vec![None; survey.frames.len()],
            levels: vec![None; levels],
            knots: 0,
        };
        for level in 0..levels {
            let mut order: Vec<(usize, Pose2)> = (0..survey.frames.len())
                .filter(|&i| level_of[i] == level && survey.frames[i].role == Role::Reference)
                .filter_map(|i| Some((i, world_from_vehicle.get(i).copied().flatten()?)))
                .collect();
            if order.is_empty() {
                continue;
            }
            order.sort_by(|a, b| {
                survey.frames[a.0]
                    .time_s
                    .total_cmp(&survey.frames[b.0].time_s)
            });
            let mut along = Vec::with_capacity(order.len());
            let mut travelled = 0.0;
            for (k, (_, p)) in order.iter().enumerate() {
                if k > 0 {
                    let q = order[k - 1].1;
                    travelled += (p.x - q.x).hypot(p.y - q.y);
                }
                along.push(travelled);
            }
            let intervals = ((travelled / spacing_m).ceil() as usize).max(1);
            let first = line.knots;
            for ((i, _), d) in order.iter().zip(&along) {
                line.place[*i] = Some(first as f64 + d / travelled.max(1e-9) * intervals as f64);
            }
            line.levels[level] = Some((first, first + intervals));
            line.knots += intervals + 1;
        }
        line
    }

    /// Where the edge from frame `from` to `to` (one level's) takes its scale: at the
    /// middle of their places.
    fn at(&self, from: usize, to: usize, level: usize) -> Option<ScaleAt> {
        let (first, last) = self.levels.get(level).copied().flatten()?;
        let (a, b) = (
            self.place.get(from).copied().flatten()?,
            self.place.get(to).copied().flatten()?,
        );
        let middle = (0.5 * (a + b)).clamp(first as f64, last as f64);
        let lower = (middle.floor() as usize).min(last - 1).max(first);
        Some(ScaleAt {
            lower,
            upper: lower + 1,
            t: middle - lower as f64,
        })
    }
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

/// The pose solve with the given edges on the back in place of the plane's
/// registrations, each edge's translation scaled where it sits between the knots (whose
/// factors are estimated with the poses): the poses and the knots' factors.
pub type Resolve<'a> =
    dyn Fn(&[Registration], &[Option<ScaleAt>], &ScaleKnots) -> (Vec<Option<Pose2>>, Vec<f64>) + 'a;

/// What [`estimate`] found.
#[derive(Clone, Debug, Default)]
pub struct ReliefEstimate {
    /// Per level of `survey.levels()`, its relief (`None`: no overlap to estimate it
    /// from).
    pub levels: Vec<Option<Relief>>,
    /// Each pair's relative pose seen on the back, in the form of a registration.
    pub edges: Vec<Registration>,
    /// Windows compared in the last round that ran.
    pub windows: usize,
    /// How many of the rounds ran (the later ones are left out where every level is
    /// found flat: see [`settle_flat_levels`]).
    pub rounds: usize,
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
    registrations: &[Registration],
    params: &crate::params::Params,
    resolve: &Resolve<'_>,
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
    let on_level: Vec<Registration> = registrations
        .iter()
        .copied()
        .filter(|r| {
            let p = r.pair;
            usable(p.from) && usable(p.to) && level_of[p.from] == level_of[p.to]
        })
        .collect();
    let pairs: Vec<Pair> = on_level.iter().map(|r| r.pair).collect();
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
    let line = ScaleLine::new(
        survey,
        world_from_vehicle,
        &level_of,
        levels.len(),
        SCALE_KNOT_SPACING_M,
    );
    let knots = ScaleKnots {
        runs: line
            .levels
            .iter()
            .flatten()
            .map(|&(first, last)| first..last + 1)
            .collect(),
        prior_sigma: SCALE_PRIOR_SIGMA,
        step_sigma: SCALE_STEP_SIGMA,
    };
    let scale_at = |edges: &[Registration]| -> Vec<Option<ScaleAt>> {
        edges
            .iter()
            .map(|e| line.at(e.pair.from, e.pair.to, level_of[e.pair.from]))
            .collect()
    };
    // The plane's registrations are as short or long as the back's depth is far: the
    // first round starts from them with their scale along the path fitted.
    let free = ScaleKnots {
        step_sigma: 1.0,
        ..knots.clone()
    };
    poses = resolve(&on_level, &scale_at(&on_level), &free).0;
    let mut layers: Vec<Option<solve::Layer>> = (0..levels.len()).map(|_| None).collect();
    // Levels found flat on a round's coarse cells, with their deviation there: they
    // are the plane, and the finer rounds leave them out.
    let mut settled: Vec<Option<f64>> = vec![None; levels.len()];
    for (r, &(round, cells)) in ROUNDS.iter().enumerate() {
        let last = r + 1 == ROUNDS.len();
        if cancel.load(Ordering::Relaxed) {
            return out;
        }
        let px_m = FINEST_PX_M * round;
        out.rounds = r + 1;
        // This round's grid, with the heights of the round before.
        reliefs = grids
            .iter()
            .zip(&reliefs)
            .zip(&settled)
            .map(|((grid, before), settled)| {
                if settled.is_some() {
                    return None;
                }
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
            .map_init(Tracker::default, |tracker, (k, p)| {
                let level = level_of[p.from];
                let relief = reliefs[level].as_ref()?;
                let (a, b) = (frames.get(&p.from)?, frames.get(&p.to)?);
                Some(measure_pair(k, a, b, relief, px_m, tracker))
            })
            .flatten()
            .collect();
        out.windows = measured.iter().map(|m| m.windows.len()).sum();
        let mut corrected = poses.clone();
        let mut misfits = std::collections::HashMap::new();
        let frames_of = |k: usize| [pairs[k].from, pairs[k].to];
        // The levels' solves are independent, each level's the same either way: side
        // by side where their systems together are small.
        let solve_one = |(level, slot): (usize, &mut Option<Relief>)| {
            let relief = slot.as_mut()?;
            let mine: Vec<&PairWindows> = measured
                .iter()
                .filter(|m| level_of[pairs[m.pair_index].from] == level)
                .collect();
            Some((level, solve_level(relief, &mine, &frames_of, last)))
        };
        let solutions: Vec<(usize, solve::LevelSolution)> = if out.windows <= SIDE_BY_SIDE_WINDOWS {
            reliefs
                .par_iter_mut()
                .enumerate()
                .filter_map(solve_one)
                .collect()
        } else {
            reliefs
                .iter_mut()
                .enumerate()
                .filter_map(solve_one)
                .collect()
        };
        for (level, mut solution) in solutions {
            layers[level] = solution.layer.take();
            for (frame, correction) in solution.corrections {
                if let Some(Some(pose)) = corrected.get_mut(frame) {
                    *pose = correction * *pose;
                }
            }
            misfits.extend(solution.misfits);
        }
        // The relative poses seen on this back place the frames for the next round.
        out.edges = pair_edges(&pairs, &corrected, &measured, &misfits);
        // Across the baseline the plane's registration is as exact as on a flat back.
        across::fuse(&mut out.edges, &on_level, &measured, &corrected, &level_of);
        // The images fix the motion over the back's depth, not its scale, and a depth
        // wrong by millimetres over tens of metres scales the motion there by a tenth
        // of a percent: the edges take the scale along the path that the solve
        // estimates with the poses ([`ScaleLine`]), so that the anchors and the odometry
        // say each stretch's length and the edges its shape.
        let at = scale_at(&out.edges);
        let (solved, factors) = resolve(&out.edges, &at, &knots);
        // The heights take their level's mean scale over its edges.
        let mut scales = vec![(0.0, 0.0); levels.len()];
        for (e, at) in out.edges.iter_mut().zip(&at) {
            let k = at.map_or(1.0, |at| at.factor(&factors));
            e.from_from_to.x *= k;
            e.from_from_to.y *= k;
            let (sum, n) = &mut scales[level_of[e.pair.from]];
            *sum += k;
            *n += 1.0;
        }
        let scales: Vec<f64> = scales
            .iter()
            .map(|&(sum, n)| if n > 0.0 { sum / n } else { 1.0 })
            .collect();
        for (level, &scale) in scales.iter().enumerate() {
            if let Some(relief) = reliefs[level].as_mut() {
                let h = level_ceiling_distance(survey, &level_of, level);
                let scaled = |z: f32, scale: f64| ((z as f64 + h) * scale - h) as f32;
                for z in relief.heights_m.iter_mut().filter(|z| z.is_finite()) {
                    *z = scaled(*z, scale);
                }
                // The layer's cells each take the scale of the stretch of path they
                // were seen from.
                if let Some(layer) = layers[level].as_mut() {
                    for (z, &k) in layer.heights_m.iter_mut().zip(&layer.pairs) {
                        let Some(p) = pairs.get(k as usize) else {
                            continue;
                        };
                        let scale = line
                            .at(p.from, p.to, level)
                            .map_or(scale, |at| at.factor(&factors));
                        *z = scaled(*z, scale);
                    }
                }
            }
        }
        poses = solved;
        if !last {
            settle_flat_levels(&mut reliefs, &mut settled);
            if reliefs.iter().all(Option::is_none) {
                break;
            }
        }
    }
    for (level, slot) in reliefs.iter_mut().enumerate() {
        // A level settled on a coarse round keeps the deviation it was settled at
        // (under [`SETTLE_WITHIN_M`], so on the plane).
        let Some(deviation) = settled[level].or_else(|| slot.as_ref().map(robust_deviation_m))
        else {
            continue;
        };
        out.deviations_m.push(deviation);
        if deviation < PLANE_WITHIN_M {
            *slot = None;
            out.plane_levels += 1;
            out.edges.retain(|e| level_of[e.pair.from] != level);
        }
        // The poses are the joint solve's; the layer and every projection onto the
        // back take the heights solved again for it.
        if let (Some(relief), Some(layer)) = (slot.as_mut(), layers[level].take()) {
            relief.heights_m = layer.heights_m;
        }
    }
    out.levels = reliefs;
    out.seconds = start.elapsed().as_secs_f64();
    out
}

/// A level whose heights on a coarse round's cells deviate less than this (metres,
/// robustly) is settled as the plane there: half of [`PLANE_WITHIN_M`], because coarse
/// cells can under-read a gentle back. On the first round's 40 cm cells a flat back
/// deviates by 1.2–1.8 mm (gravel through both lenses, the procedural ceiling), the
/// default simulation's 3 cm relief by 10–14 mm, but one level of the mixed
/// photographs through the fisheye lens by 5.1 mm (9.6 mm after the last round), and
/// 3 cm of rock by 24–32 mm.
const SETTLE_WITHIN_M: f64 = 0.5 * PLANE_WITHIN_M;

/// Takes the levels whose heights on a round's cells deviate less than
/// [`SETTLE_WITHIN_M`] out of the rounds after it, as the plane, with that deviation in
/// `settled`: their finer rounds would only find the plane again, and a survey under a
/// flat back pays for the first round alone.
fn settle_flat_levels(reliefs: &mut [Option<Relief>], settled: &mut [Option<f64>]) {
    for (slot, settled) in reliefs.iter_mut().zip(settled.iter_mut()) {
        let Some(deviation) = slot.as_ref().map(robust_deviation_m) else {
            continue;
        };
        if deviation < SETTLE_WITHIN_M {
            *slot = None;
            *settled = Some(deviation);
        }
    }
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

    #[test]
    fn levels_flat_within_the_noise_are_settled_and_rough_ones_go_on() {
        let level = |amplitude_m: f32| {
            let mut r = Relief::covering(0.4, [0.0, -4.0, 8.0, 0.0], 1_000).unwrap();
            for (k, z) in r.heights_m.iter_mut().enumerate() {
                // Up, level and down in turn, a few cells not estimated.
                *z = if k % 17 == 5 {
                    f32::NAN
                } else {
                    amplitude_m * (k % 3) as f32 - amplitude_m
                };
            }
            Some(r)
        };
        // 1.5 mm, 3.5 mm (under the plane's 6 mm, but not surely flat on coarse
        // cells) and 2 cm either side of the plane; a level with no overlap.
        let mut reliefs = vec![level(0.0015), level(0.0035), level(0.02), None];
        let mut settled = vec![None; 4];
        settle_flat_levels(&mut reliefs, &mut settled);
        assert!(reliefs[0].is_none() && reliefs[3].is_none());
        assert!(reliefs[1].is_some() && reliefs[2].is_some());
        let deviation = settled[0].unwrap();
        assert!((deviation - 1.4826 * 0.0015).abs() < 1e-6, "{deviation}");
        assert_eq!(settled[1..], [None, None, None]);
    }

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
    fn the_scale_s_knots_run_along_each_level_s_path_no_further_apart_than_their_spacing() {
        // Ten frames a metre apart on one level (9 m), knots at most 4 m apart: three
        // intervals of 3 m, four knots; the frames of a second level start their own.
        let survey = drive(&[]);
        let poses: Vec<Option<Pose2>> = survey.frames.iter().map(|f| f.odom).collect();
        let mut level_of = vec![0; 10];
        let line = ScaleLine::new(&survey, &poses, &level_of, 1, 4.0);
        assert_eq!((line.knots, line.levels.clone()), (4, vec![Some((0, 3))]));
        let at = line.at(0, 1, 0).unwrap();
        assert_eq!((at.lower, at.upper), (0, 1));
        assert!((at.t - 0.5 / 3.0).abs() < 1e-12, "{at:?}");
        // The last edge is in the last interval; a frame on no path has no scale.
        let last = line.at(8, 9, 0).unwrap();
        assert_eq!((last.lower, last.upper), (2, 3));
        assert!((last.t - 5.0 / 6.0).abs() < 1e-12, "{last:?}");
        assert_eq!(line.at(0, 11, 0), None);
        // Two levels: 0–4 (4 m, one interval) and 5–9 (4 m).
        level_of[5..].fill(1);
        let line = ScaleLine::new(&survey, &poses, &level_of, 2, 4.0);
        assert_eq!(line.levels, vec![Some((0, 1)), Some((2, 3))]);
        let second = line.at(5, 6, 1).unwrap();
        assert_eq!((second.lower, second.upper), (2, 3));
        assert!((second.t - 0.125).abs() < 1e-12, "{second:?}");
    }
}
