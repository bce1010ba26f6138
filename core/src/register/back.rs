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

use super::{Pair, Registration, SIGMA_FLOOR_M, TURN_SIGMA_FLOOR_RAD};
use crate::geometry::Pose2;
use crate::preprocess::{Back, PreparedFrame, ProjectionTable, prepare_frame_on_back};
use crate::relief::Relief;
use crate::survey::{Role, Survey};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};

/// The rounds' pixel sizes, as multiples of the finest (1 cm), and their cells, as
/// multiples of `relief.cell_m`: the coarse rounds take parallax of decimetres within a
/// window's reach on a coarse grid, the fine one the detail.
const ROUNDS: [(f64, f64); 3] = [(4.0, 4.0), (2.0, 2.0), (2.0, 1.0)];
/// The part of each frame compared (forward, left), metres: a pinhole frame's
/// footprint, the middle of a fisheye's (whose far field sees the back at grazing
/// angles through few pixels, at the cost of most of the work).
const WINDOW_M: [f64; 2] = [6.0, 4.5];
/// The finest round's pixel, metres.
const FINEST_PX_M: f64 = 0.01;
/// The most cells a level's grid may have (a 10 cm grid over 4 km²).
const MAX_CELLS: usize = 400_000_000;
/// A window's gradient energy per pixel below this (grey levels², patch-normalised
/// frames) is featureless: it measures no shift.
const MIN_TEXTURE: f64 = 2.0;
/// Residuals beyond this many of their sigmas are down-weighted (Huber).
const HUBER_K: f64 = 2.0;
/// Prior sigma of a cell's height change in a round, metres (holds cells only weakly
/// observed).
const PRIOR_SIGMA_M: f64 = 0.3;
/// Sigma of the height difference between neighbouring cells, metres per cell: the
/// back is continuous where it is not broken, and the Huber loss lets it break.
const SMOOTH_SIGMA_M: f64 = 0.05;
/// The windows overlap and their errors are correlated: each pair's rigid sigmas are
/// the least-squares ones times this.
const PAIR_SIGMA_INFLATION: f64 = 3.0;
/// Passes of the robust solve (each re-weights the residuals of the one before).
const IRLS_PASSES: usize = 2;
/// The conjugate gradients stop at this many iterations, or where the residual's
/// squared norm is below this fraction of the right-hand side's.
const CG_ITERATIONS: usize = 150;
const CG_TOLERANCE: f64 = 1e-9;
/// Cells observed by fewer windows than this are left "not estimated".
const MIN_OBSERVATIONS: u32 = 2;

/// Secant steps of each level's scale (see [`fit_scales`]).
const SCALE_STEPS: usize = 4;

/// Each level's scale of its edges at which the solve keeps their lengths: the root of
/// [`scale_misfit`] by secant steps from 1, where each misfit takes a solve.
fn fit_scales(
    edges: &[Registration],
    levels: usize,
    level_of: &[usize],
    resolve: &dyn Fn(&[Registration]) -> Vec<Option<Pose2>>,
) -> Vec<f64> {
    let misfits = |scales: &[f64]| -> Vec<Option<f64>> {
        let scaled: Vec<Registration> = edges
            .iter()
            .map(|e| {
                let mut e = *e;
                let k = scales[level_of[e.pair.from]];
                e.from_from_to.x *= k;
                e.from_from_to.y *= k;
                e
            })
            .collect();
        let solved = resolve(&scaled);
        (0..levels)
            .map(|level| scale_misfit(&scaled, &solved, &|e| level_of[e.pair.from] == level))
            .collect()
    };
    let mut previous: Vec<f64> = vec![1.0; levels];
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
        for level in 0..levels {
            let (ds, dm) = (
                current[level] - previous[level],
                m_now[level] - m_prev[level],
            );
            if m_now[level].abs() < 1e-7 || ds == 0.0 || dm == 0.0 {
                continue;
            }
            // Within ±2 % of the start: a scale beyond that is not the back's depth.
            next[level] = (current[level] - m_now[level] * ds / dm).clamp(0.98, 1.02);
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

/// The scale the solve gives a level's edges against their own: the weighted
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

/// One window's measured shift of a pair: frame `to`'s picture of the cell is at the
/// cell plus `shift_m` in frame `from`'s (world metres), with its information matrix.
#[derive(Clone, Copy, Debug)]
struct Window {
    cell: u32,
    position: [f64; 2],
    shift_m: [f64; 2],
    /// `[xx, xy, yy]`, 1/m².
    info: [f64; 3],
    /// The shift per metre of height here: the cameras' baseline over their distance
    /// `h + z0` to the back so far.
    baseline: [f64; 2],
}

/// A pair's windows and what the parallax of its cameras is per metre of height.
struct PairWindows {
    pair_index: usize,
    centre: [f64; 2],
    /// The two cameras' positions, world.
    cameras: [[f64; 2]; 2],
    windows: Vec<Window>,
}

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
        let frames_of = |k: usize| [pairs[k].from, pairs[k].to];
        for (level, slot) in reliefs.iter_mut().enumerate() {
            let Some(relief) = slot.as_mut() else {
                continue;
            };
            let mine: Vec<&PairWindows> = measured
                .iter()
                .filter(|m| level_of[pairs[m.pair_index].from] == level)
                .collect();
            for (frame, correction) in solve_level(relief, &mine, &frames_of) {
                if let Some(Some(pose)) = corrected.get_mut(frame) {
                    *pose = correction * *pose;
                }
            }
        }
        // The relative poses seen on this back place the frames for the next round.
        out.edges = pair_edges(&pairs, &corrected, &measured);
        // The images fix the motion over the back's depth, not its scale: the scale of
        // the edges is the one the poses had. The anchors and odometry fix it: each
        // level's edges are scaled until the solve keeps their lengths (secant steps on
        // the scale), and the back's height with them.
        let scales = fit_scales(&out.edges, levels.len(), &level_of, resolve);
        for (level, &scale) in scales.iter().enumerate() {
            for e in out
                .edges
                .iter_mut()
                .filter(|e| level_of[e.pair.from] == level)
            {
                e.from_from_to.x *= scale;
                e.from_from_to.y *= scale;
            }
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
    let mut heights: Vec<f64> = relief
        .heights_m
        .iter()
        .filter(|z| z.is_finite())
        .map(|&z| z as f64)
        .collect();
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

/// Every frame of a pair, patch-normalised on the back of `reliefs`, at `px_m`.
fn prepare_frames(
    survey: &Survey,
    poses: &[Option<Pose2>],
    pairs: &[Pair],
    reliefs: &[Option<Relief>],
    level_of: &[usize],
    params: &crate::params::Params,
    px_m: f64,
) -> HashMap<usize, (PreparedFrame, Pose2, f64)> {
    let mut wanted: Vec<usize> = pairs.iter().flat_map(|p| [p.from, p.to]).collect();
    wanted.sort_unstable();
    wanted.dedup();
    let tables: Vec<ProjectionTable> = survey
        .manifest
        .cameras
        .iter()
        .map(|c| ProjectionTable::new(c, px_m * 4.0).cropped(WINDOW_M[0], WINDOW_M[1]))
        .collect();
    // The patch-normalisation window, in metres as the mosaic's.
    let l_patch = {
        let l = (params.mosaic.l_patch as f64 * params.mosaic.resolution_m / px_m).round() as u32;
        l.max(3) | 1
    };
    wanted
        .par_iter()
        .filter_map(|&i| {
            let frame = survey.frames.get(i)?;
            let camera = survey.manifest.cameras.get(frame.camera)?;
            let pose = poses.get(i).copied().flatten()?;
            let image = crate::imageio::load_gray(&survey.image_path(frame)).ok()?;
            if (image.width, image.height) != (camera.intrinsics.width, camera.intrinsics.height) {
                return None;
            }
            let world_from_camera = pose * camera.vehicle_from_camera;
            let relief = reliefs.get(level_of[i])?.as_ref()?;
            let prepared = prepare_frame_on_back(
                &image,
                tables.get(frame.camera)?,
                &world_from_camera,
                px_m,
                l_patch,
                params.mosaic.gamma_r,
                None,
                Some(Back {
                    relief,
                    ceiling_distance_m: camera.ceiling_distance_m,
                }),
                None,
            );
            Some((i, (prepared, world_from_camera, camera.ceiling_distance_m)))
        })
        .collect()
}

/// The windows of one pair: each cell whose window both frames see whole, shifted by
/// Lucas–Kanade until it matches.
fn measure_pair(
    pair_index: usize,
    from: &(PreparedFrame, Pose2, f64),
    to: &(PreparedFrame, Pose2, f64),
    relief: &Relief,
    px_m: f64,
) -> PairWindows {
    let (a, ca, h) = (&from.0, &from.1, from.2);
    let (b, cb) = (&to.0, &to.1);
    let half = ((0.6 * relief.cell_m / px_m).ceil() as i64).max(3);
    let overlap = a.rect.intersect(&b.rect);
    let mut windows = Vec::new();
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    if !overlap.is_empty() {
        let (c_lo, c_hi) = (overlap.c0, overlap.c0 + overlap.width as i64);
        let (q_lo, q_hi) = (overlap.q0, overlap.q0 + overlap.height as i64);
        // The cells whose centres fall in the overlap.
        let cell_px = relief.cell_m / px_m;
        let i_lo = ((c_lo as f64 / cell_px).floor() as i64 - relief.c0).max(0) as usize;
        let i_hi = ((c_hi as f64 / cell_px).ceil() as i64 - relief.c0).clamp(0, relief.width as i64)
            as usize;
        let j_lo = ((q_lo as f64 / cell_px).floor() as i64 - relief.q0).max(0) as usize;
        let j_hi = ((q_hi as f64 / cell_px).ceil() as i64 - relief.q0)
            .clamp(0, relief.height as i64) as usize;
        for j in j_lo..j_hi {
            for i in i_lo..i_hi {
                // Half the cells, in a checkerboard that alternates from pair to pair:
                // a cell's other pairs see it (and the smoothness fills nothing).
                if (i + j + pair_index) % 2 == 1 {
                    continue;
                }
                let p = relief.cell_centre(i, j);
                let (pc, pq) = (
                    (p[0] / px_m - 0.5).round() as i64,
                    (-p[1] / px_m - 0.5).round() as i64,
                );
                let margin = 2 * half + 1;
                if pc - margin < c_lo
                    || pc + margin >= c_hi
                    || pq - margin < q_lo
                    || pq + margin >= q_hi
                {
                    continue;
                }
                let Some((shift, info)) = track_window(a, b, pc, pq, half) else {
                    continue;
                };
                let position = crate::grid::pixel_centre_in_world(pc, pq, px_m);
                windows.push(Window {
                    cell: (j * relief.width + i) as u32,
                    position,
                    // Columns run along +x, rows along -y.
                    shift_m: [shift[0] * px_m, -shift[1] * px_m],
                    info: [
                        info[0] / (px_m * px_m),
                        -info[1] / (px_m * px_m),
                        info[2] / (px_m * px_m),
                    ],
                    baseline: {
                        let depth = h + relief.height_at(position);
                        [(cb.x - ca.x) / depth, (cb.y - ca.y) / depth]
                    },
                });
                sx += position[0];
                sy += position[1];
                n += 1.0;
            }
        }
    }
    let centre = if n > 0.0 {
        [sx / n, sy / n]
    } else {
        [ca.x, ca.y]
    };
    PairWindows {
        pair_index,
        centre,
        cameras: [[ca.x, ca.y], [cb.x, cb.y]],
        windows,
    }
}

/// Lucas–Kanade (inverse compositional, translation, gain and bias per window) of the
/// window of `2 half + 1` pixels centred on global pixel `(pc, pq)` of `a`, in `b`:
/// the shift (columns, rows) that carries `a`'s window onto `b`'s picture of it and its
/// information matrix `[cc, cq, qq]` in pixels; `None` where it is featureless, not
/// wholly seen, or does not converge.
fn track_window(
    a: &PreparedFrame,
    b: &PreparedFrame,
    pc: i64,
    pq: i64,
    half: i64,
) -> Option<([f64; 2], [f64; 3])> {
    let side = (2 * half + 1) as usize;
    let n = side * side;
    let at = |f: &PreparedFrame, c: i64, q: i64| -> Option<f64> {
        let (x, y) = (c - f.rect.c0, q - f.rect.q0);
        if x < 0 || y < 0 || x >= f.rect.width as i64 || y >= f.rect.height as i64 {
            return None;
        }
        let k = y as usize * f.rect.width as usize + x as usize;
        (f.valid[k] != 0).then(|| f.value[k] as f64)
    };
    let mut t = Vec::with_capacity(n);
    let mut g = Vec::with_capacity(n);
    for dy in -half..=half {
        for dx in -half..=half {
            let (c, q) = (pc + dx, pq + dy);
            let v = at(a, c, q)?;
            let gx = (at(a, c + 1, q)? - at(a, c - 1, q)?) / 2.0;
            let gy = (at(a, c, q + 1)? - at(a, c, q - 1)?) / 2.0;
            t.push(v);
            g.push([gx, gy]);
        }
    }
    let mean_t = t.iter().sum::<f64>() / n as f64;
    for v in t.iter_mut() {
        *v -= mean_t;
    }
    let var_t = t.iter().map(|v| v * v).sum::<f64>() / n as f64;
    let (mut hxx, mut hxy, mut hyy) = (0.0, 0.0, 0.0);
    for [gx, gy] in &g {
        hxx += gx * gx;
        hxy += gx * gy;
        hyy += gy * gy;
    }
    let det = hxx * hyy - hxy * hxy;
    let trace = hxx + hyy;
    let min_eig = trace / 2.0 - ((trace / 2.0).powi(2) - det).max(0.0).sqrt();
    if !(min_eig / n as f64 > MIN_TEXTURE && var_t > 1.0 && det > 0.0) {
        return None;
    }
    let mut s = [0.0f64, 0.0];
    let mut j = vec![0.0; n];
    let mut residual_var = f64::INFINITY;
    for _ in 0..10 {
        // `b` sampled at the window shifted by `s`, bilinear.
        let (fc, fq) = (s[0].floor(), s[1].floor());
        let (tc, tq) = (s[0] - fc, s[1] - fq);
        let (oc, oq) = (fc as i64, fq as i64);
        let mut k = 0;
        for dy in -half..=half {
            for dx in -half..=half {
                let (c, q) = (pc + dx + oc, pq + dy + oq);
                let (v00, v10) = (at(b, c, q)?, at(b, c + 1, q)?);
                let (v01, v11) = (at(b, c, q + 1)?, at(b, c + 1, q + 1)?);
                let top = v00 + (v10 - v00) * tc;
                let bottom = v01 + (v11 - v01) * tc;
                j[k] = top + (bottom - top) * tq;
                k += 1;
            }
        }
        let mean_j = j.iter().sum::<f64>() / n as f64;
        let var_j = j.iter().map(|v| (v - mean_j).powi(2)).sum::<f64>() / n as f64;
        if var_j <= 1e-9 {
            return None;
        }
        let gain = (var_t / var_j).sqrt();
        let (mut bx, mut by, mut sq) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let e = (j[k] - mean_j) * gain - t[k];
            bx += g[k][0] * e;
            by += g[k][1] * e;
            sq += e * e;
        }
        residual_var = sq / (n as f64 - 2.0);
        let dx = (hyy * bx - hxy * by) / det;
        let dy = (hxx * by - hxy * bx) / det;
        s = [s[0] - dx, s[1] - dy];
        if s[0].abs() > half as f64 || s[1].abs() > half as f64 {
            return None;
        }
        if dx * dx + dy * dy < 1e-4 {
            break;
        }
    }
    let sigma2 = residual_var.max(1.0);
    Some((s, [hxx / sigma2, hxy / sigma2, hyy / sigma2]))
}

/// One window as the solve uses it: its unknowns, design rows and information.
struct Observation {
    cell: usize,
    /// The first of each frame's three unknowns (`from`, `to`).
    frames: [usize; 2],
    /// The shift per metre of height.
    baseline: [f64; 2],
    /// The window's position from each frame's camera, world metres.
    from_a: [f64; 2],
    from_b: [f64; 2],
    info: [f64; 3],
    shift_m: [f64; 2],
    weight: f64,
}

impl Observation {
    /// The shift the unknowns `v` predict: the parallax of the cell's height change,
    /// `from`'s correction less `to`'s, each a translation and a turn about its camera.
    #[inline]
    fn predict(&self, v: &[f64]) -> [f64; 2] {
        let (a, b) = (self.frames[0], self.frames[1]);
        let dz = v[self.cell];
        let [ax, ay] = self.from_a;
        let [bx, by] = self.from_b;
        [
            self.baseline[0] * dz + v[a] - v[b] - v[a + 2] * ay + v[b + 2] * by,
            self.baseline[1] * dz + v[a + 1] - v[b + 1] + v[a + 2] * ax - v[b + 2] * bx,
        ]
    }

    /// The design's column `c` (`[dz, t_x, t_y, θ of from, t_x, t_y, θ of to]`).
    fn column(&self, c: usize) -> [f64; 2] {
        let [ax, ay] = self.from_a;
        let [bx, by] = self.from_b;
        match c {
            0 => self.baseline,
            1 => [1.0, 0.0],
            2 => [0.0, 1.0],
            3 => [-ay, ax],
            4 => [-1.0, 0.0],
            5 => [0.0, -1.0],
            _ => [by, -bx],
        }
    }

    /// Adds `Jᵀ W e` into `out`.
    #[inline]
    fn add_back(&self, e: [f64; 2], out: &mut [f64]) {
        let ie = info_times(&self.info, e);
        let (g0, g1) = (ie[0] * self.weight, ie[1] * self.weight);
        let (a, b) = (self.frames[0], self.frames[1]);
        let [ax, ay] = self.from_a;
        let [bx, by] = self.from_b;
        out[self.cell] += self.baseline[0] * g0 + self.baseline[1] * g1;
        out[a] += g0;
        out[a + 1] += g1;
        out[a + 2] += -ay * g0 + ax * g1;
        out[b] -= g0;
        out[b + 1] -= g1;
        out[b + 2] += by * g0 - bx * g1;
    }
}

/// Prior sigmas of a frame's correction in a round (translation, metres; rotation,
/// radians): they hold only what the images leave free, the map's rigid place and the
/// back's mean height against the scale of the poses.
const FRAME_PRIOR: [f64; 2] = [0.01, 0.005];

/// Solves one level's heights (added to `relief`) and each frame's rigid correction
/// from the windows, by conjugate gradients on the robust normal equations; returns
/// each frame's correction as the world transform that carries its placed picture
/// onto where it belongs (`world_from_vehicle' = correction * world_from_vehicle`).
fn solve_level(
    relief: &mut Relief,
    pairs: &[&PairWindows],
    frames_of: &dyn Fn(usize) -> [usize; 2],
) -> HashMap<usize, Pose2> {
    // Unknowns: observed cells, then three per frame.
    let mut cells: HashMap<u32, usize> = HashMap::new();
    let mut seen: Vec<u32> = Vec::new();
    let mut order: Vec<u32> = Vec::new();
    for p in pairs {
        for w in &p.windows {
            let n = cells.len();
            let slot = *cells.entry(w.cell).or_insert(n);
            if slot == seen.len() {
                seen.push(0);
                order.push(w.cell);
            }
            seen[slot] += 1;
        }
    }
    let nc = cells.len();
    let mut frame_slot: HashMap<usize, usize> = HashMap::new();
    let mut frame_camera: Vec<[f64; 2]> = Vec::new();
    for p in pairs.iter().filter(|p| !p.windows.is_empty()) {
        for (side, frame) in frames_of(p.pair_index).into_iter().enumerate() {
            if let std::collections::hash_map::Entry::Vacant(v) = frame_slot.entry(frame) {
                v.insert(nc + 3 * frame_camera.len());
                frame_camera.push(p.cameras[side]);
            }
        }
    }
    let unknowns = nc + 3 * frame_camera.len();
    if nc == 0 {
        relief.heights_m.fill(f32::NAN);
        return HashMap::new();
    }
    let z0: Vec<f64> = order
        .iter()
        .map(|&cell| {
            let v = relief.heights_m[cell as usize];
            if v.is_finite() { v as f64 } else { 0.0 }
        })
        .collect();
    let mut observations: Vec<Observation> = Vec::new();
    for p in pairs {
        let [fa, fb] = frames_of(p.pair_index);
        let (Some(&sa), Some(&sb)) = (frame_slot.get(&fa), frame_slot.get(&fb)) else {
            continue;
        };
        for w in &p.windows {
            let [ca, cb] = p.cameras;
            observations.push(Observation {
                cell: cells[&w.cell],
                frames: [sa, sb],
                baseline: w.baseline,
                from_a: [w.position[0] - ca[0], w.position[1] - ca[1]],
                from_b: [w.position[0] - cb[0], w.position[1] - cb[1]],
                info: w.info,
                shift_m: w.shift_m,
                weight: 1.0,
            });
        }
    }
    // Neighbouring observed cells (right and down), for the smoothness.
    let mut links: Vec<(usize, usize, f64)> = Vec::new();
    for (k, &cell) in order.iter().enumerate() {
        let (i, j) = (cell as usize % relief.width, cell as usize / relief.width);
        if i + 1 < relief.width
            && let Some(&r) = cells.get(&(cell + 1))
        {
            links.push((k, r, 1.0));
        }
        if j + 1 < relief.height
            && let Some(&d) = cells.get(&(cell + relief.width as u32))
        {
            links.push((k, d, 1.0));
        }
    }
    let smooth = 1.0 / (SMOOTH_SIGMA_M * SMOOTH_SIGMA_M);
    let prior = 1.0 / (PRIOR_SIGMA_M * PRIOR_SIGMA_M);
    let frame_prior = [
        1.0 / (FRAME_PRIOR[0] * FRAME_PRIOR[0]),
        1.0 / (FRAME_PRIOR[0] * FRAME_PRIOR[0]),
        1.0 / (FRAME_PRIOR[1] * FRAME_PRIOR[1]),
    ];
    let mut x = vec![0.0; unknowns];
    for _ in 0..IRLS_PASSES {
        let apply = |v: &[f64], out: &mut [f64]| {
            out.iter_mut().for_each(|o| *o = 0.0);
            for k in 0..nc {
                out[k] += prior * v[k];
            }
            for k in nc..unknowns {
                out[k] += frame_prior[(k - nc) % 3] * v[k];
            }
            for &(a, b, w) in &links {
                let d = smooth * w * (v[a] - v[b]);
                out[a] += d;
                out[b] -= d;
            }
            // Fixed chunks summed in order: the same sums whatever the threads do.
            let parts: Vec<Vec<f64>> = observations
                .par_chunks(1 << 16)
                .map(|chunk| {
                    let mut acc = vec![0.0; unknowns];
                    for o in chunk {
                        o.add_back(o.predict(v), &mut acc);
                    }
                    acc
                })
                .collect();
            for part in &parts {
                out.iter_mut().zip(part).for_each(|(o, s)| *o += s);
            }
        };
        let mut rhs = vec![0.0; unknowns];
        for &(a, b, w) in &links {
            // Smoothness of the whole height: the round's start is part of it.
            let d = -smooth * w * (z0[a] - z0[b]);
            rhs[a] += d;
            rhs[b] -= d;
        }
        for o in &observations {
            o.add_back(o.shift_m, &mut rhs);
        }
        // Block-Jacobi preconditioner: a cell's diagonal, a frame's 3 x 3.
        let mut diag = vec![prior; nc];
        for &(a, b, w) in &links {
            diag[a] += smooth * w;
            diag[b] += smooth * w;
        }
        let mut blocks = vec![[[0.0f64; 3]; 3]; frame_camera.len()];
        for block in blocks.iter_mut() {
            for (u, row) in block.iter_mut().enumerate() {
                row[u] = frame_prior[u];
            }
        }
        for o in &observations {
            let col = |u: usize| o.column(u);
            diag[o.cell] += dot_info(&o.info, col(0), col(0)) * o.weight;
            for side in 0..2 {
                let block = &mut blocks[(o.frames[side] - nc) / 3];
                let first = 1 + 3 * side;
                for (r, row) in block.iter_mut().enumerate() {
                    for (s, cell) in row.iter_mut().enumerate() {
                        *cell += dot_info(&o.info, col(first + r), col(first + s)) * o.weight;
                    }
                }
            }
        }
        let inverses: Vec<[[f64; 3]; 3]> = blocks.iter().map(invert3).collect();
        let precondition = |r: &[f64], z: &mut [f64]| {
            for k in 0..nc {
                z[k] = r[k] / diag[k];
            }
            for (f, inv) in inverses.iter().enumerate() {
                let base = nc + 3 * f;
                for u in 0..3 {
                    z[base + u] = (0..3).map(|v| inv[u][v] * r[base + v]).sum();
                }
            }
        };
        conjugate_gradients(
            &apply,
            &precondition,
            &rhs,
            &mut x,
            CG_ITERATIONS,
            CG_TOLERANCE,
        );
        // Robust weights from the residuals.
        for o in observations.iter_mut() {
            let pred = o.predict(&x);
            let e = [o.shift_m[0] - pred[0], o.shift_m[1] - pred[1]];
            let m = (dot_info(&o.info, e, e).max(0.0) / 2.0).sqrt();
            o.weight = if m <= HUBER_K { 1.0 } else { HUBER_K / m };
        }
        for (a, b, w) in links.iter_mut() {
            let m = ((z0[*a] + x[*a]) - (z0[*b] + x[*b])).abs() / SMOOTH_SIGMA_M;
            *w = if m <= HUBER_K { 1.0 } else { HUBER_K / m };
        }
    }
    relief.heights_m.fill(f32::NAN);
    for k in 0..nc {
        if seen[k] >= MIN_OBSERVATIONS {
            relief.heights_m[order[k] as usize] = (z0[k] + x[k]) as f32;
        }
    }
    frame_slot
        .iter()
        .map(|(&frame, &base)| {
            let (t, theta) = ([x[base], x[base + 1]], x[base + 2]);
            // x ↦ c + t + R(θ)(x - c) about the frame's camera, as a pose.
            let [cx, cy] = frame_camera[(base - nc) / 3];
            let (s, c) = theta.sin_cos();
            let tx = cx + t[0] - (c * cx - s * cy);
            let ty = cy + t[1] - (s * cx + c * cy);
            (frame, Pose2::new(tx, ty, theta))
        })
        .collect()
}

/// The rigid misalignment of a pair's pictures about the pair's centre: columns
/// `[t_x, t_y, θ]`.
#[inline]
fn pair_design(p: &PairWindows, w: &Window) -> [[f64; 3]; 2] {
    let (dx, dy) = (w.position[0] - p.centre[0], w.position[1] - p.centre[1]);
    [[1.0, 0.0, -dy], [0.0, 1.0, dx]]
}

#[inline]
fn info_times(info: &[f64; 3], v: [f64; 2]) -> [f64; 2] {
    [
        info[0] * v[0] + info[1] * v[1],
        info[1] * v[0] + info[2] * v[1],
    ]
}

#[inline]
fn dot_info(info: &[f64; 3], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ib = info_times(info, b);
    a[0] * ib[0] + a[1] * ib[1]
}

fn invert3(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let m3 = nalgebra::Matrix3::from_fn(|r, c| m[r][c]);
    let inv = m3.try_inverse().unwrap_or_else(|| {
        nalgebra::Matrix3::from_diagonal(
            &m3.diagonal().map(|d| if d > 0.0 { 1.0 / d } else { 0.0 }),
        )
    });
    [
        [inv[(0, 0)], inv[(0, 1)], inv[(0, 2)]],
        [inv[(1, 0)], inv[(1, 1)], inv[(1, 2)]],
        [inv[(2, 0)], inv[(2, 1)], inv[(2, 2)]],
    ]
}

/// Preconditioned conjugate gradients for `A x = b` from `x`.
fn conjugate_gradients(
    apply: &dyn Fn(&[f64], &mut [f64]),
    precondition: &dyn Fn(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    iterations: usize,
    tolerance: f64,
) -> usize {
    let n = b.len();
    let mut ax = vec![0.0; n];
    apply(x, &mut ax);
    let mut r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    let mut z = vec![0.0; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let b_norm: f64 = b.iter().map(|v| v * v).sum::<f64>().max(1e-300);
    let mut ap = vec![0.0; n];
    for it in 0..iterations {
        let rr: f64 = r.iter().map(|v| v * v).sum();
        if rr <= tolerance * b_norm {
            return it;
        }
        apply(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap.is_nan() || pap <= 0.0 {
            return it;
        }
        let alpha = rz / pap;
        for k in 0..n {
            x[k] += alpha * p[k];
            r[k] -= alpha * ap[k];
        }
        precondition(&r, &mut z);
        let rz_next: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_next / rz;
        rz = rz_next;
        for k in 0..n {
            p[k] = z[k] + beta * p[k];
        }
    }
    iterations
}

/// Each pair's relative pose from the corrected poses (`from_from_to =
/// world_from_from⁻¹ · world_from_to`), with sigmas from its windows' information.
fn pair_edges(
    pairs: &[Pair],
    poses: &[Option<Pose2>],
    measured: &[PairWindows],
) -> Vec<Registration> {
    measured
        .iter()
        .filter_map(|m| {
            let pair = pairs[m.pair_index];
            if m.windows.len() < 12 {
                return None;
            }
            let (a, b) = (poses[pair.from]?, poses[pair.to]?);
            let from_from_to = a.inverse() * b;
            // The rigid part's information (heights held), in world axes.
            let mut info = nalgebra::Matrix3::<f64>::zeros();
            for w in &m.windows {
                let jac = pair_design(m, w);
                for r in 0..3 {
                    for c in 0..3 {
                        info[(r, c)] +=
                            dot_info(&w.info, [jac[0][r], jac[1][r]], [jac[0][c], jac[1][c]]);
                    }
                }
            }
            let cov = info.try_inverse()?;
            // Translation sigmas along and across the motion, in `from`'s axes.
            let d = [b.x - a.x, b.y - a.y];
            let len = d[0].hypot(d[1]).max(1e-9);
            let (u, v) = ([d[0] / len, d[1] / len], [-d[1] / len, d[0] / len]);
            let var_along = u[0] * u[0] * cov[(0, 0)]
                + 2.0 * u[0] * u[1] * cov[(0, 1)]
                + u[1] * u[1] * cov[(1, 1)];
            let var_across = v[0] * v[0] * cov[(0, 0)]
                + 2.0 * v[0] * v[1] * cov[(0, 1)]
                + v[1] * v[1] * cov[(1, 1)];
            let k = PAIR_SIGMA_INFLATION;
            let along = (k * var_along.max(0.0).sqrt()).max(SIGMA_FLOOR_M);
            let across = (k * var_across.max(0.0).sqrt()).max(SIGMA_FLOOR_M);
            Some(Registration {
                pair,
                from_from_to,
                sigma_m: along.max(across),
                sigma_across_m: across.min(along),
                sigma_rad: (k * cov[(2, 2)].max(0.0).sqrt()).max(TURN_SIGMA_FLOOR_RAD),
                confidence: 1.0,
                score: m.windows.len() as f64,
                depth_step: None,
            })
        })
        .collect()
}
