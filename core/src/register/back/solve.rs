//! The relief's least squares: every cell's height and every frame's rigid correction
//! from the windows' shifts, robust (Huber) and smooth between neighbouring cells, by
//! conjugate gradients preconditioned with the frames' reduced system (the cells
//! eliminated, a few steps a solve); and the pairs' relative poses, with their sigmas,
//! from the corrected frames.

use super::normal::{
    FramesReduced, Observation, Pattern, conjugate_gradients, dot_info, info_times, invert3,
};
use super::windows::{PairWindows, Window};
use crate::geometry::Pose2;
use crate::register::{Pair, Registration, SIGMA_FLOOR_M, TURN_SIGMA_FLOOR_RAD};
use crate::relief::Relief;
use std::collections::HashMap;

/// Residuals beyond this many of their sigmas are down-weighted (Huber).
const HUBER_K: f64 = 2.0;

/// The robust weight of a residual `m` of its sigmas (Huber at [`HUBER_K`]).
#[inline]
fn huber_weight(m: f64) -> f64 {
    if m <= HUBER_K { 1.0 } else { HUBER_K / m }
}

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
/// squared norm is below this fraction of the right-hand side's (with the reduced
/// frames' preconditioner, 1 to 4 steps on the rock surveys; with the diagonal blocks
/// alone, where that cannot be factored, up to all of them).
const CG_ITERATIONS: usize = 150;

const CG_TOLERANCE: f64 = 1e-9;

/// The most conjugate-gradient steps of a pass of [`layer_heights`] (the cells alone,
/// each step a pass over the cells and their links).
const LAYER_CG_ITERATIONS: usize = 400;

/// Passes of [`layer_heights`]' robust solve.
const LAYER_PASSES: usize = 3;

/// Cells observed by fewer windows than this are left "not estimated".
pub(super) const MIN_OBSERVATIONS: u32 = 2;

/// Prior sigmas of a frame's correction in a round (translation, metres; rotation,
/// radians): they hold only what the images leave free, the map's rigid place and the
/// back's mean height against the scale of the poses.
const FRAME_PRIOR: [f64; 2] = [0.01, 0.005];

/// Sigma of the height difference between neighbouring cells in the layer's own solve
/// (see [`layer_heights`]), metres per cell.
const LAYER_SMOOTH_SIGMA_M: f64 = 0.004;

/// The relief layer's heights of a level, with the pair each cell's first window came
/// from (whose scale along the path the cell takes).
pub(super) struct Layer {
    /// The grid's cells, row by row, NaN where not estimated.
    pub(super) heights_m: Vec<f32>,
    /// Each cell's pair (`PairWindows::pair_index`), `u32::MAX` where not estimated.
    pub(super) pairs: Vec<u32>,
}

/// What [`solve_level`] found besides the heights.
#[derive(Default)]
pub(super) struct LevelSolution {
    /// The heights for the relief layer (see [`layer_heights`]), where asked for.
    pub(super) layer: Option<Layer>,
    /// Each frame's correction, the world transform that carries its placed picture
    /// onto where it belongs (`world_from_vehicle' = correction * world_from_vehicle`).
    pub(super) corrections: HashMap<usize, Pose2>,
    /// Each pair's misfit: its windows' mean squared residual per component in their
    /// sigmas, robustly weighted, against the level's median pair's (see
    /// [`pair_edges`]).
    pub(super) misfits: HashMap<usize, f64>,
}

/// Solves one level's heights (added to `relief`) and each frame's rigid correction
/// from the windows, by conjugate gradients on the robust normal equations.
pub(super) fn solve_level(
    relief: &mut Relief,
    pairs: &[&PairWindows],
    frames_of: &dyn Fn(usize) -> [usize; 2],
    with_layer: bool,
) -> LevelSolution {
    // Unknowns: observed cells (in the order the windows first see them), then three
    // per frame.
    let mut cells = CellSlots::new(relief.width * relief.height);
    let mut seen: Vec<u32> = Vec::new();
    let mut order: Vec<u32> = Vec::new();
    let mut first_pair: Vec<u32> = Vec::new();
    for p in pairs {
        for w in &p.windows {
            let Some(slot) = cells.slot_or_insert(w.cell) else {
                continue;
            };
            if slot == seen.len() {
                seen.push(0);
                order.push(w.cell);
                first_pair.push(p.pair_index as u32);
            }
            seen[slot] += 1;
        }
    }
    let nc = cells.len;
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
        return LevelSolution::default();
    }
    let z0: Vec<f64> = order
        .iter()
        .map(|&cell| {
            let v = relief.heights_m[cell as usize];
            if v.is_finite() { v as f64 } else { 0.0 }
        })
        .collect();
    let mut observations: Vec<Observation> =
        Vec::with_capacity(pairs.iter().map(|p| p.windows.len()).sum());
    for p in pairs {
        let [fa, fb] = frames_of(p.pair_index);
        let (Some(&sa), Some(&sb)) = (frame_slot.get(&fa), frame_slot.get(&fb)) else {
            continue;
        };
        for w in &p.windows {
            let [ca, cb] = p.cameras;
            let Some(cell) = cells.get(w.cell) else {
                continue;
            };
            observations.push(Observation {
                pair: p.pair_index,
                cell,
                frames: [sa, sb],
                baseline: w.baseline,
                from_a: [w.position[0] - ca[0], w.position[1] - ca[1]],
                from_b: [w.position[0] - cb[0], w.position[1] - cb[1]],
                info: w.info,
                shift_m: w.shift_m,
                weight: 1.0,
                misfit: 0.0,
            });
        }
    }
    // Neighbouring observed cells (right and down), for the smoothness.
    let mut links: Vec<(usize, usize, f64)> = Vec::with_capacity(2 * order.len());
    for (k, &cell) in order.iter().enumerate() {
        let (i, j) = (cell as usize % relief.width, cell as usize / relief.width);
        if i + 1 < relief.width
            && let Some(r) = cells.get(cell + 1)
        {
            links.push((k, r, 1.0));
        }
        if j + 1 < relief.height
            && let Some(d) = cells.get(cell + relief.width as u32)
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
    let frame_of: Vec<[usize; 2]> = observations
        .iter()
        .map(|o| [(o.frames[0] - nc) / 3, (o.frames[1] - nc) / 3])
        .collect();
    let pattern = Pattern::new(nc, frame_camera.len(), &observations, &frame_of);

    let mut x = vec![0.0; unknowns];
    for _ in 0..IRLS_PASSES {
        let normal = pattern.assemble(&observations, &frame_of, &links, smooth, prior, frame_prior);
        let apply = |v: &[f64], out: &mut [f64]| normal.apply(v, out);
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
        // The preconditioner: the normal matrix without the smoothness between cells,
        // inverted exactly (the frames' reduced system factored); block-Jacobi where
        // that system cannot be factored.
        let reduced = FramesReduced::new(&normal);
        let inverses: Vec<[[f64; 3]; 3]> = match reduced {
            Some(_) => Vec::new(),
            None => normal.frame_diag.iter().map(invert3).collect(),
        };
        let precondition = |r: &[f64], z: &mut [f64]| match &reduced {
            Some(reduced) => reduced.solve(&normal, r, z),
            None => {
                for k in 0..nc {
                    z[k] = r[k] / normal.diag[k];
                }
                for (f, inv) in inverses.iter().enumerate() {
                    let base = nc + 3 * f;
                    for u in 0..3 {
                        z[base + u] = (0..3).map(|v| inv[u][v] * r[base + v]).sum();
                    }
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
            o.misfit = dot_info(&o.info, e, e).max(0.0);
            let m = (o.misfit / 2.0).sqrt();
            o.weight = huber_weight(m);
        }
        for (a, b, w) in links.iter_mut() {
            let m = ((z0[*a] + x[*a]) - (z0[*b] + x[*b])).abs() / SMOOTH_SIGMA_M;
            *w = huber_weight(m);
        }
    }
    relief.heights_m.fill(f32::NAN);
    for k in 0..nc {
        if seen[k] >= MIN_OBSERVATIONS {
            relief.heights_m[order[k] as usize] = (z0[k] + x[k]) as f32;
        }
    }
    let layer = with_layer.then(|| {
        let z = layer_heights(&observations, &links, &x, &z0, nc, prior);
        let mut layer = Layer {
            heights_m: vec![f32::NAN; relief.heights_m.len()],
            pairs: vec![u32::MAX; relief.heights_m.len()],
        };
        for k in 0..nc {
            if seen[k] >= MIN_OBSERVATIONS {
                layer.heights_m[order[k] as usize] = z[k] as f32;
                layer.pairs[order[k] as usize] = first_pair[k];
            }
        }
        layer
    });
    // Each pair's residuals in their sigmas, at the last weights (a pair whose windows
    // the solve could not agree with is less sure than its information says).
    let mut sums: HashMap<usize, (f64, f64)> = HashMap::new();
    for o in &observations {
        let sum = sums.entry(o.pair).or_insert((0.0, 0.0));
        sum.0 += o.weight * o.misfit;
        sum.1 += 2.0 * o.weight;
    }
    let raw: Vec<(usize, f64)> = sums
        .into_iter()
        .filter(|(_, (_, n))| *n > 0.0)
        .map(|(pair, (sq, n))| (pair, sq / n))
        .collect();
    let mut sorted: Vec<f64> = raw.iter().map(|&(_, m)| m).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(1.0);
    let misfits = raw
        .into_iter()
        .map(|(pair, m)| (pair, if median > 0.0 { m / median } else { 1.0 }))
        .collect();
    let corrections = frame_slot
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
        .collect();
    LevelSolution {
        layer,
        corrections,
        misfits,
    }
}

/// The heights again with the frames held where the joint solve put them, under a
/// stronger smoothness ([`LAYER_SMOOTH_SIGMA_M`], robust): what the relief layer and
/// every projection onto the back take. The joint solve's weak smoothness leaves the
/// frames free of how smooth the back is (stronger, it bends the poses on rock of 10 cm:
/// 2.2 → 3.0 mm RMS), but leaves each cell with the noise of its few windows where the
/// texture is weak. `x` is the joint solve's (cells, then frames), `z0` the round's
/// starting heights, the windows at their last weights; returns each cell's height.
fn layer_heights(
    observations: &[Observation],
    links: &[(usize, usize, f64)],
    x: &[f64],
    z0: &[f64],
    nc: usize,
    prior: f64,
) -> Vec<f64> {
    // Each window's residual at the joint solve and its information along the
    // parallax: the cells' change `dz` from there leaves `e - baseline dz`.
    let residuals: Vec<([f64; 2], [f64; 2])> = observations
        .iter()
        .map(|o| {
            let pred = o.predict(x);
            (
                [o.shift_m[0] - pred[0], o.shift_m[1] - pred[1]],
                info_times(&o.info, o.baseline),
            )
        })
        .collect();
    let smooth = 1.0 / (LAYER_SMOOTH_SIGMA_M * LAYER_SMOOTH_SIGMA_M);
    let joint: Vec<f64> = (0..nc).map(|k| z0[k] + x[k]).collect();
    let mut dz = vec![0.0; nc];
    let mut link_weights = vec![1.0; links.len()];
    let mut window_weights: Vec<f64> = observations.iter().map(|o| o.weight).collect();
    for _ in 0..LAYER_PASSES {
        let mut diag = vec![prior; nc];
        let mut rhs: Vec<f64> = (0..nc).map(|k| -prior * x[k]).collect();
        for ((o, (e, ib)), &w) in observations.iter().zip(&residuals).zip(&window_weights) {
            diag[o.cell] += w * (ib[0] * o.baseline[0] + ib[1] * o.baseline[1]);
            rhs[o.cell] += w * (ib[0] * e[0] + ib[1] * e[1]);
        }
        for (&(a, b, _), &w) in links.iter().zip(&link_weights) {
            let sw = smooth * w;
            diag[a] += sw;
            diag[b] += sw;
            let d = sw * (joint[a] - joint[b]);
            rhs[a] -= d;
            rhs[b] += d;
        }
        let apply = |v: &[f64], out: &mut [f64]| {
            for k in 0..nc {
                out[k] = diag[k] * v[k];
            }
            for (&(a, b, _), &w) in links.iter().zip(&link_weights) {
                let sw = smooth * w;
                out[a] -= sw * v[b];
                out[b] -= sw * v[a];
            }
        };
        let precondition = |r: &[f64], out: &mut [f64]| {
            for k in 0..nc {
                out[k] = r[k] / diag[k];
            }
        };
        conjugate_gradients(
            &apply,
            &precondition,
            &rhs,
            &mut dz,
            LAYER_CG_ITERATIONS,
            CG_TOLERANCE,
        );
        for ((o, (e, _)), w) in observations
            .iter()
            .zip(&residuals)
            .zip(window_weights.iter_mut())
        {
            let d = dz[o.cell];
            let r = [e[0] - o.baseline[0] * d, e[1] - o.baseline[1] * d];
            let m = (dot_info(&o.info, r, r).max(0.0) / 2.0).sqrt();
            *w = huber_weight(m);
        }
        for ((a, b, _), w) in links.iter().zip(link_weights.iter_mut()) {
            let m = ((joint[*a] + dz[*a]) - (joint[*b] + dz[*b])).abs() / LAYER_SMOOTH_SIGMA_M;
            *w = huber_weight(m);
        }
    }
    (0..nc).map(|k| joint[k] + dz[k]).collect()
}

/// Each grid cell's unknown, by the cell's index in the grid.
struct CellSlots {
    slots: Vec<u32>,
    len: usize,
}

impl CellSlots {
    const NONE: u32 = u32::MAX;

    fn new(cells: usize) -> Self {
        Self {
            slots: vec![Self::NONE; cells],
            len: 0,
        }
    }

    /// The cell's unknown, a new one where it has none; `None` off the grid.
    fn slot_or_insert(&mut self, cell: u32) -> Option<usize> {
        let slot = self.slots.get_mut(cell as usize)?;
        if *slot == Self::NONE {
            *slot = self.len as u32;
            self.len += 1;
        }
        Some(*slot as usize)
    }

    fn get(&self, cell: u32) -> Option<usize> {
        self.slots
            .get(cell as usize)
            .filter(|&&s| s != Self::NONE)
            .map(|&s| s as usize)
    }
}

/// The rigid misalignment of a pair's pictures about the pair's centre: columns
/// `[t_x, t_y, θ]`.
#[inline]
fn pair_design(p: &PairWindows, w: &Window) -> [[f64; 3]; 2] {
    let (dx, dy) = (w.position[0] - p.centre[0], w.position[1] - p.centre[1]);
    [[1.0, 0.0, -dy], [0.0, 1.0, dx]]
}

/// Each pair's relative pose from the corrected poses (`from_from_to =
/// world_from_from⁻¹ · world_from_to`), with sigmas from its windows' information,
/// inflated by its misfit where that is above its level's median pair's (`misfits`, by
/// pair index: a pair whose windows disagree with the solve is not as sure as its
/// windows' information says).
pub(super) fn pair_edges(
    pairs: &[Pair],
    poses: &[Option<Pose2>],
    measured: &[PairWindows],
    misfits: &HashMap<usize, f64>,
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
            let misfit = misfits.get(&m.pair_index).copied().unwrap_or(1.0);
            let k = PAIR_SIGMA_INFLATION * misfit.max(1.0).sqrt();
            let along = (k * var_along.max(0.0).sqrt()).max(SIGMA_FLOOR_M);
            let across = (k * var_across.max(0.0).sqrt()).max(SIGMA_FLOOR_M);
            Some(Registration {
                pair,
                from_from_to,
                sigma_m: along,
                sigma_across_m: across,
                sigma_rad: (k * cov[(2, 2)].max(0.0).sqrt()).max(TURN_SIGMA_FLOOR_RAD),
                confidence: 1.0,
                score: m.windows.len() as f64,
                depth_step: None,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::rng::Rng;

    /// Pair `k`'s windows between cameras `[ca, cb]`, about the cameras' midpoint.
    fn pair_windows(k: usize, cameras: [[f64; 2]; 2], windows: Vec<Window>) -> PairWindows {
        let [ca, cb] = cameras;
        PairWindows {
            pair_index: k,
            centre: [0.5 * (ca[0] + cb[0]), 0.5 * (ca[1] + cb[1])],
            cameras,
            windows,
        }
    }

    /// Five frames along a back that rises and falls by 2 cm over metres, every window
    /// a millimetre off: the layer's heights are nearer the back than the joint solve's,
    /// and the frames' corrections are the same bits with or without the layer.
    #[test]
    fn the_layer_s_heights_are_smoother_and_leave_the_frames_as_they_were() {
        let mut rng = Rng::new(9);
        let h = 2.5;
        let back = |p: [f64; 2]| 0.02 * (p[0] * 2.0).sin() * (p[1] * 1.5).cos();
        let cameras: Vec<[f64; 2]> = (0..5).map(|k| [0.5 * k as f64, 0.0]).collect();
        let pairs: Vec<(usize, usize)> = (0..4)
            .flat_map(|k| [(k, k + 1)])
            .chain([(0, 2), (2, 4)])
            .collect();
        let grid = Relief::covering(0.1, [-1.0, -0.8, 3.0, 0.8], 1 << 20).unwrap();
        let sigma = 0.001;
        let measured: Vec<PairWindows> = pairs
            .iter()
            .enumerate()
            .map(|(k, &(a, b))| {
                let (ca, cb) = (cameras[a], cameras[b]);
                let baseline = [(cb[0] - ca[0]) / h, (cb[1] - ca[1]) / h];
                let mut windows = Vec::new();
                for j in 0..grid.height {
                    for i in 0..grid.width {
                        let position = grid.cell_centre(i, j);
                        // Seen from both cameras: within 1.2 m of each.
                        if (position[0] - ca[0]).abs() > 1.2 || (position[0] - cb[0]).abs() > 1.2 {
                            continue;
                        }
                        let z = back(position);
                        windows.push(Window {
                            cell: (j * grid.width + i) as u32,
                            position,
                            shift_m: [
                                baseline[0] * z + rng.gauss(sigma),
                                baseline[1] * z + rng.gauss(sigma),
                            ],
                            info: [1.0 / (sigma * sigma), 0.0, 1.0 / (sigma * sigma)],
                            baseline,
                        });
                    }
                }
                pair_windows(k, [ca, cb], windows)
            })
            .collect();
        let mine: Vec<&PairWindows> = measured.iter().collect();
        let frames_of = |k: usize| [pairs[k].0, pairs[k].1];
        let mut joint = grid.clone();
        let without = solve_level(&mut joint, &mine, &frames_of, false);
        let mut again = grid.clone();
        let with = solve_level(&mut again, &mine, &frames_of, true);
        let bits = |r: &Relief| r.heights_m.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&joint),
            bits(&again),
            "the joint solve's heights do not depend on the layer"
        );
        for (frame, correction) in &without.corrections {
            assert_eq!(with.corrections[frame], *correction);
        }
        let layer = with.layer.unwrap();
        let error = |heights: &[f32]| {
            let (mut sum, mut n) = (0.0, 0.0);
            for j in 0..grid.height {
                for i in 0..grid.width {
                    let z = heights[j * grid.width + i];
                    if z.is_finite() {
                        sum += (z as f64 - back(grid.cell_centre(i, j))).powi(2);
                        n += 1.0;
                    }
                }
            }
            assert!(n > 300.0, "{n} cells estimated");
            (sum / n).sqrt()
        };
        let (of_joint, of_layer) = (error(&joint.heights_m), error(&layer.heights_m));
        assert!(
            of_layer < 0.8 * of_joint,
            "layer {:.2} mm against the joint solve's {:.2} mm RMS",
            of_layer * 1e3,
            of_joint * 1e3
        );
        assert!(
            layer
                .pairs
                .iter()
                .zip(&layer.heights_m)
                .all(|(&p, z)| z.is_finite() == (p != u32::MAX))
        );
    }

    /// Three frames over a flat back, every cell seen by each pair; the third pair's
    /// windows scattered twenty times their sigmas.
    #[test]
    fn a_pair_whose_windows_disagree_with_the_solve_gets_sigmas_to_match() {
        let mut rng = Rng::new(5);
        let h = 2.5;
        let cameras = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]];
        let pairs = [(0, 1), (1, 2), (0, 2)];
        let mut relief = Relief::covering(0.1, [-1.5, -1.0, 2.5, 1.0], 1 << 20).unwrap();
        relief.heights_m.fill(0.0);
        let sigma = 0.01;
        let measured: Vec<PairWindows> = pairs
            .iter()
            .enumerate()
            .map(|(k, &(a, b))| {
                let (ca, cb): ([f64; 2], [f64; 2]) = (cameras[a], cameras[b]);
                let scatter = if k == 2 { 20.0 * sigma } else { sigma };
                let mut windows = Vec::new();
                for j in 0..relief.height {
                    for i in 0..relief.width {
                        let position = relief.cell_centre(i, j);
                        windows.push(Window {
                            cell: (j * relief.width + i) as u32,
                            position,
                            shift_m: [rng.gauss(scatter), rng.gauss(scatter)],
                            info: [1.0 / (sigma * sigma), 0.0, 1.0 / (sigma * sigma)],
                            baseline: [(cb[0] - ca[0]) / h, (cb[1] - ca[1]) / h],
                        });
                    }
                }
                pair_windows(k, [ca, cb], windows)
            })
            .collect();
        let mine: Vec<&PairWindows> = measured.iter().collect();
        let frames_of = |k: usize| [pairs[k].0, pairs[k].1];
        let solution = solve_level(&mut relief, &mine, &frames_of, false);
        let misfit = |k: usize| solution.misfits[&k];
        assert!(
            misfit(0) < 1.5 && misfit(1) < 1.5,
            "{}, {}",
            misfit(0),
            misfit(1)
        );
        assert!(misfit(2) > 10.0, "{}", misfit(2));
        let pair_list: Vec<Pair> = pairs
            .iter()
            .map(|&(from, to)| Pair {
                from,
                to,
                loop_closure: false,
            })
            .collect();
        let poses: Vec<Option<Pose2>> = cameras
            .iter()
            .map(|c| Some(Pose2::new(c[0], c[1], 0.0)))
            .collect();
        let edges = pair_edges(&pair_list, &poses, &measured, &solution.misfits);
        let plain = pair_edges(&pair_list, &poses, &measured, &HashMap::new());
        assert_eq!(
            edges[0].sigma_m, plain[0].sigma_m,
            "a pair at the median keeps its sigma"
        );
        assert!(
            edges[2].sigma_m > 3.0 * plain[2].sigma_m,
            "{} against {}",
            edges[2].sigma_m,
            plain[2].sigma_m
        );
    }
}
