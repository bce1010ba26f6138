//! The relief solve's normal equations: each window's design rows ([`Observation`]),
//! where the normal matrix has entries ([`Pattern`]) and its values at the present
//! robust weights ([`Normal`]), the frames' reduced system that preconditions it
//! ([`FramesReduced`]), and the preconditioned conjugate gradients.

use rayon::prelude::*;
use std::collections::HashMap;

/// One window as the solve uses it: its unknowns, design rows and information.
pub(super) struct Observation {
    /// The pair's index among the survey's pairs (`PairWindows::pair_index`).
    pub(super) pair: usize,
    pub(super) cell: usize,
    /// The first of each frame's three unknowns (`from`, `to`).
    pub(super) frames: [usize; 2],
    /// The shift per metre of height.
    pub(super) baseline: [f64; 2],
    /// The window's position from each frame's camera, world metres.
    pub(super) from_a: [f64; 2],
    pub(super) from_b: [f64; 2],
    pub(super) info: [f64; 3],
    pub(super) shift_m: [f64; 2],
    pub(super) weight: f64,
    /// The squared residual in its sigmas at the last solve (`eᵀ info e`).
    pub(super) misfit: f64,
}

impl Observation {
    /// The shift the unknowns `v` predict: the parallax of the cell's height change,
    /// `from`'s correction less `to`'s, each a translation and a turn about its camera.
    #[inline]
    pub(super) fn predict(&self, v: &[f64]) -> [f64; 2] {
        let (a, b) = (self.frames[0], self.frames[1]);
        let dz = v[self.cell];
        let [ax, ay] = self.from_a;
        let [bx, by] = self.from_b;
        [
            self.baseline[0] * dz + v[a] - v[b] - v[a + 2] * ay + v[b + 2] * by,
            self.baseline[1] * dz + v[a + 1] - v[b + 1] + v[a + 2] * ax - v[b + 2] * bx,
        ]
    }

    /// Adds `Jᵀ W e` into `out`.
    #[inline]
    pub(super) fn add_back(&self, e: [f64; 2], out: &mut [f64]) {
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

/// The most entries a row of the reduced frames' factor may have on average.
const MAX_FACTOR_PER_UNKNOWN: usize = 96;

/// The frames' system with the cells eliminated, the smoothness between cells left
/// out: `S = F - Eᵀ D⁻¹ E` (`D` the cells' diagonal, `E` their blocks against the
/// frames, `F` the frames' blocks), factored. With it the preconditioner inverts the
/// normal matrix less the smoothness exactly: the cells and the frames their windows
/// join are what holds the conjugate gradients back, and the smoothness is weak beside
/// the windows.
pub(super) struct FramesReduced {
    cholesky: nalgebra_sparse::factorization::CscCholesky<f64>,
}

impl FramesReduced {
    pub(super) fn new(normal: &Normal<'_>) -> Option<Self> {
        let p = normal.pattern;
        // Each frame's blocks against itself and the frames after it.
        let mut rows: Vec<Vec<(usize, [[f64; 3]; 3])>> = vec![Vec::new(); p.frames];
        let mut add = |f: usize, g: usize, block: [[f64; 3]; 3]| {
            let (f, g, block) = if f <= g {
                (f, g, block)
            } else {
                (g, f, transposed(&block))
            };
            let row = &mut rows[f];
            let slot = match row.iter().position(|(h, _)| *h == g) {
                Some(i) => i,
                None => {
                    row.push((g, [[0.0; 3]; 3]));
                    row.len() - 1
                }
            };
            for (to, from) in row[slot].1.iter_mut().zip(&block) {
                for (t, v) in to.iter_mut().zip(from) {
                    *t += v;
                }
            }
        };
        for (f, m) in normal.frame_diag.iter().enumerate() {
            add(f, f, *m);
        }
        for (&[a, b], m) in p.frame_pairs.iter().zip(&normal.pair_blocks) {
            add(a, b, *m);
        }
        for c in 0..p.cells {
            let scale = -1.0 / normal.diag[c];
            let range = p.cell_start[c]..p.cell_start[c + 1];
            for e in range.clone() {
                for e2 in e..range.end {
                    let (b, b2) = (&normal.entries[e], &normal.entries[e2]);
                    let block = [0, 1, 2].map(|r| [0, 1, 2].map(|k| scale * b[r] * b2[k]));
                    add(p.entry_frame[e], p.entry_frame[e2], block);
                }
            }
        }
        let n = 3 * p.frames;
        let mut coo = nalgebra_sparse::CooMatrix::<f64>::new(n, n);
        for (f, row) in rows.iter().enumerate() {
            for &(g, block) in row {
                for (r, line) in block.iter().enumerate() {
                    for (k, &v) in line.iter().enumerate() {
                        coo.push(3 * f + r, 3 * g + k, v);
                        if f != g {
                            coo.push(3 * g + k, 3 * f + r, v);
                        }
                    }
                }
            }
        }
        let matrix = nalgebra_sparse::CscMatrix::from(&coo);
        // Frames join the frames near them along the path, so the factor stays within a
        // band; where passes over one drift join frames far apart in the order, the
        // factor fills in, and past a bound the diagonal blocks do instead.
        let symbolic =
            nalgebra_sparse::factorization::CscSymbolicCholesky::factor(matrix.pattern().clone());
        if symbolic.l_pattern().nnz() > MAX_FACTOR_PER_UNKNOWN * n.max(1) {
            return None;
        }
        let cholesky = nalgebra_sparse::factorization::CscCholesky::factor_numerical(
            symbolic,
            matrix.values(),
        )
        .ok()?;
        Some(Self { cholesky })
    }

    /// `z = M⁻¹ r` for `M` the normal matrix without the cells' smoothness.
    pub(super) fn solve(&self, normal: &Normal<'_>, r: &[f64], z: &mut [f64]) {
        let p = normal.pattern;
        let nc = p.cells;
        let mut t = nalgebra::DVector::from_column_slice(&r[nc..]);
        for (c, (&rc, &d)) in r[..nc].iter().zip(&normal.diag).enumerate() {
            let y = rc / d;
            for e in p.cell_start[c]..p.cell_start[c + 1] {
                let (f, b) = (3 * p.entry_frame[e], &normal.entries[e]);
                t[f] -= b[0] * y;
                t[f + 1] -= b[1] * y;
                t[f + 2] -= b[2] * y;
            }
        }
        let frames = self.cholesky.solve(&t);
        let frames = frames.column(0);
        z[nc..]
            .iter_mut()
            .zip(frames.iter())
            .for_each(|(z, v)| *z = *v);
        for c in 0..nc {
            let mut sum = r[c];
            for e in p.cell_start[c]..p.cell_start[c + 1] {
                let (f, b) = (3 * p.entry_frame[e], &normal.entries[e]);
                sum -= b[0] * frames[f] + b[1] * frames[f + 1] + b[2] * frames[f + 2];
            }
            z[c] = sum / normal.diag[c];
        }
    }
}

fn transposed(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[c][r]))
}

/// Cells a product of the normal matrix takes at a time (fixed, so that its sums are
/// the same whatever the threads do).
const CELL_CHUNK: usize = 4096;

/// Where the normal matrix of a level's solve has entries: each cell's frames (the
/// frames of the windows on it, once each), each window's two of them, and each pair
/// of frames that windows join. Fixed by the windows; the values change with the robust
/// weights ([`Pattern::assemble`]).
pub(super) struct Pattern {
    cells: usize,
    frames: usize,
    /// Cell `c`'s entries are `cell_start[c]..cell_start[c + 1]`.
    cell_start: Vec<usize>,
    entry_frame: Vec<usize>,
    /// Each window's entries for its two frames.
    window_entries: Vec<[usize; 2]>,
    /// The frame pairs, `(from, to)` with `from != to`, and each window's.
    frame_pairs: Vec<[usize; 2]>,
    window_pair: Vec<usize>,
}

/// The normal matrix `Jᵀ W J` plus the priors and the smoothness, assembled:
/// a cell's diagonal, its 1 × 3 blocks against its frames, the frames' 3 × 3 diagonal
/// blocks and the 3 × 3 blocks between frames a window joins. A cell's windows mostly
/// come from different pairs, so it has about an entry a window, but a product takes six
/// multiply-adds an entry where it took some forty a window.
pub(super) struct Normal<'p> {
    pattern: &'p Pattern,
    pub(super) diag: Vec<f64>,
    links: Vec<(usize, usize, f64)>,
    entries: Vec<[f64; 3]>,
    pub(super) frame_diag: Vec<[[f64; 3]; 3]>,
    pair_blocks: Vec<[[f64; 3]; 3]>,
}

impl Pattern {
    pub(super) fn new(
        cells: usize,
        frames: usize,
        observations: &[Observation],
        frame_of: &[[usize; 2]],
    ) -> Self {
        // The windows by cell (a counting sort, in the windows' order within a cell).
        let mut count = vec![0usize; cells + 1];
        for o in observations {
            count[o.cell + 1] += 1;
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let mut by_cell = vec![0usize; observations.len()];
        let mut next = count.clone();
        for (k, o) in observations.iter().enumerate() {
            by_cell[next[o.cell]] = k;
            next[o.cell] += 1;
        }
        let mut cell_start = Vec::with_capacity(cells + 1);
        let mut entry_frame = Vec::new();
        let mut window_entries = vec![[0usize; 2]; observations.len()];
        for c in 0..cells {
            let first = entry_frame.len();
            cell_start.push(first);
            for &k in &by_cell[count[c]..count[c + 1]] {
                for side in 0..2 {
                    let f = frame_of[k][side];
                    let at = match entry_frame[first..].iter().position(|&e| e == f) {
                        Some(i) => first + i,
                        None => {
                            entry_frame.push(f);
                            entry_frame.len() - 1
                        }
                    };
                    window_entries[k][side] = at;
                }
            }
        }
        cell_start.push(entry_frame.len());
        let mut pair_index: HashMap<[usize; 2], usize> = HashMap::new();
        let mut frame_pairs = Vec::new();
        let window_pair = frame_of
            .iter()
            .map(|&fs| {
                *pair_index.entry(fs).or_insert_with(|| {
                    frame_pairs.push(fs);
                    frame_pairs.len() - 1
                })
            })
            .collect();
        Self {
            cells,
            frames,
            cell_start,
            entry_frame,
            window_entries,
            frame_pairs,
            window_pair,
        }
    }

    /// The normal matrix at the windows' present weights.
    pub(super) fn assemble(
        &self,
        observations: &[Observation],
        frame_of: &[[usize; 2]],
        links: &[(usize, usize, f64)],
        smooth: f64,
        prior: f64,
        frame_prior: [f64; 3],
    ) -> Normal<'_> {
        let mut diag = vec![prior; self.cells];
        let links: Vec<(usize, usize, f64)> =
            links.iter().map(|&(a, b, w)| (a, b, smooth * w)).collect();
        for &(a, b, w) in &links {
            diag[a] += w;
            diag[b] += w;
        }
        let mut entries = vec![[0.0; 3]; self.entry_frame.len()];
        let mut frame_diag = vec![[[0.0; 3]; 3]; self.frames];
        for block in frame_diag.iter_mut() {
            for (u, row) in block.iter_mut().enumerate() {
                row[u] = frame_prior[u];
            }
        }
        let mut pair_blocks = vec![[[0.0; 3]; 3]; self.frame_pairs.len()];
        for (k, o) in observations.iter().enumerate() {
            let w = o.weight;
            let info = [o.info[0] * w, o.info[1] * w, o.info[2] * w];
            let [ax, ay] = o.from_a;
            let [bx, by] = o.from_b;
            // The design's columns: the height, then each frame's translation and turn.
            let ja = [[1.0, 0.0], [0.0, 1.0], [-ay, ax]];
            let jb = [[-1.0, 0.0], [0.0, -1.0], [by, -bx]];
            let ib = info_times(&info, o.baseline);
            let ija = ja.map(|c| info_times(&info, c));
            let ijb = jb.map(|c| info_times(&info, c));
            let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
            diag[o.cell] += dot(o.baseline, ib);
            let [ea, eb] = self.window_entries[k];
            for u in 0..3 {
                entries[ea][u] += dot(ja[u], ib);
                entries[eb][u] += dot(jb[u], ib);
            }
            let [fa, fb] = frame_of[k];
            let block = &mut pair_blocks[self.window_pair[k]];
            for r in 0..3 {
                for c in 0..3 {
                    frame_diag[fa][r][c] += dot(ja[r], ija[c]);
                    frame_diag[fb][r][c] += dot(jb[r], ijb[c]);
                    block[r][c] += dot(ja[r], ijb[c]);
                }
            }
        }
        Normal {
            pattern: self,
            diag,
            links,
            entries,
            frame_diag,
            pair_blocks,
        }
    }
}

impl Normal<'_> {
    /// `out = N v`, cells first, then three per frame.
    pub(super) fn apply(&self, v: &[f64], out: &mut [f64]) {
        let p = self.pattern;
        let nc = p.cells;
        let (cells_v, frames_v) = v.split_at(nc);
        let (cells_out, frames_out) = out.split_at_mut(nc);
        // Each chunk of cells: its own rows, and its share of the frames' rows.
        let shares: Vec<Vec<f64>> = cells_out
            .par_chunks_mut(CELL_CHUNK)
            .enumerate()
            .map(|(chunk, rows)| {
                let mut share = vec![0.0; 3 * p.frames];
                for (i, row) in rows.iter_mut().enumerate() {
                    let c = chunk * CELL_CHUNK + i;
                    let vc = cells_v[c];
                    let mut sum = self.diag[c] * vc;
                    for e in p.cell_start[c]..p.cell_start[c + 1] {
                        let f = 3 * p.entry_frame[e];
                        let b = &self.entries[e];
                        sum += b[0] * frames_v[f] + b[1] * frames_v[f + 1] + b[2] * frames_v[f + 2];
                        share[f] += b[0] * vc;
                        share[f + 1] += b[1] * vc;
                        share[f + 2] += b[2] * vc;
                    }
                    *row = sum;
                }
                share
            })
            .collect();
        for &(a, b, w) in &self.links {
            cells_out[a] -= w * cells_v[b];
            cells_out[b] -= w * cells_v[a];
        }
        frames_out.iter_mut().for_each(|o| *o = 0.0);
        for share in &shares {
            frames_out.iter_mut().zip(share).for_each(|(o, s)| *o += s);
        }
        let block_times = |m: &[[f64; 3]; 3], x: &[f64], transpose: bool| -> [f64; 3] {
            let at = |r: usize, c: usize| if transpose { m[c][r] } else { m[r][c] };
            [0, 1, 2].map(|r| at(r, 0) * x[0] + at(r, 1) * x[1] + at(r, 2) * x[2])
        };
        for (f, m) in self.frame_diag.iter().enumerate() {
            let y = block_times(m, &frames_v[3 * f..3 * f + 3], false);
            frames_out[3 * f..3 * f + 3]
                .iter_mut()
                .zip(y)
                .for_each(|(o, y)| *o += y);
        }
        for (&[a, b], m) in p.frame_pairs.iter().zip(&self.pair_blocks) {
            let ya = block_times(m, &frames_v[3 * b..3 * b + 3], false);
            let yb = block_times(m, &frames_v[3 * a..3 * a + 3], true);
            frames_out[3 * a..3 * a + 3]
                .iter_mut()
                .zip(ya)
                .for_each(|(o, y)| *o += y);
            frames_out[3 * b..3 * b + 3]
                .iter_mut()
                .zip(yb)
                .for_each(|(o, y)| *o += y);
        }
    }
}

#[inline]
pub(super) fn info_times(info: &[f64; 3], v: [f64; 2]) -> [f64; 2] {
    [
        info[0] * v[0] + info[1] * v[1],
        info[1] * v[0] + info[2] * v[1],
    ]
}

#[inline]
pub(super) fn dot_info(info: &[f64; 3], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ib = info_times(info, b);
    a[0] * ib[0] + a[1] * ib[1]
}

pub(super) fn invert3(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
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
pub(super) fn conjugate_gradients(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The assembly of [`the_assembled_normal_matrix_gives_the_windows_product`]'s
    /// random level.
    fn random_level(rng: &mut Rng) -> (usize, usize, Vec<Observation>, Vec<[usize; 2]>) {
        let (nc, nf) = (40, 5);
        let mut observations = Vec::new();
        for k in 0..300 {
            let a = rng.below(nf);
            let b = (a + 1 + rng.below(nf - 1)) % nf;
            let (i00, i11) = (rng.range(0.5, 2.0), rng.range(0.5, 2.0));
            observations.push(Observation {
                pair: 0,
                cell: (k * 7 + rng.below(3)) % nc,
                frames: [nc + 3 * a, nc + 3 * b],
                baseline: [rng.range(-0.3, 0.3), rng.range(-0.1, 0.1)],
                from_a: [rng.range(-2.0, 2.0), rng.range(-1.5, 1.5)],
                from_b: [rng.range(-2.0, 2.0), rng.range(-1.5, 1.5)],
                info: [i00, rng.range(-0.3, 0.3), i11],
                shift_m: [0.0, 0.0],
                weight: rng.range(0.2, 1.0),
                misfit: 0.0,
            });
        }
        let frame_of: Vec<[usize; 2]> = observations
            .iter()
            .map(|o| [(o.frames[0] - nc) / 3, (o.frames[1] - nc) / 3])
            .collect();
        (nc, nf, observations, frame_of)
    }

    #[test]
    fn the_reduced_frames_invert_the_normal_matrix_less_the_smoothness_and_speed_the_solve() {
        let mut rng = Rng::new(8);
        let (nc, nf, observations, frame_of) = random_level(&mut rng);
        let links: Vec<(usize, usize, f64)> = (0..nc - 1).map(|c| (c, c + 1, 0.7)).collect();
        let pattern = Pattern::new(nc, nf, &observations, &frame_of);
        // The smoothness weak beside the windows, as a level's is (its 1 / 0.05² per
        // cell against the windows' information of thousands).
        let normal = pattern.assemble(&observations, &frame_of, &links, 0.02, 0.1, [2.0; 3]);
        let reduced = FramesReduced::new(&normal).expect("the frames' system is positive");
        let unknowns = nc + 3 * nf;
        let r: Vec<f64> = (0..unknowns).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut z = vec![0.0; unknowns];
        reduced.solve(&normal, &r, &mut z);
        // The normal matrix less its smoothness between cells, times z, is r.
        let mut back = vec![0.0; unknowns];
        normal.apply(&z, &mut back);
        for &(a, b, w) in &normal.links {
            back[a] += w * z[b];
            back[b] += w * z[a];
        }
        for (k, (got, want)) in back.iter().zip(&r).enumerate() {
            assert!(
                (got - want).abs() < 1e-9,
                "unknown {k}: {got} against {want}"
            );
        }
        // The conjugate gradients with it reach the solution in a few steps, with the
        // cells' and frames' diagonal blocks alone in many more.
        let apply = |v: &[f64], out: &mut [f64]| normal.apply(v, out);
        let inverses: Vec<[[f64; 3]; 3]> = normal.frame_diag.iter().map(invert3).collect();
        let jacobi = |r: &[f64], z: &mut [f64]| {
            for k in 0..nc {
                z[k] = r[k] / normal.diag[k];
            }
            for (f, inv) in inverses.iter().enumerate() {
                for u in 0..3 {
                    z[nc + 3 * f + u] = (0..3).map(|v| inv[u][v] * r[nc + 3 * f + v]).sum();
                }
            }
        };
        let exact = |r: &[f64], z: &mut [f64]| reduced.solve(&normal, r, z);
        let (mut x_exact, mut x_jacobi) = (vec![0.0; unknowns], vec![0.0; unknowns]);
        let steps_exact = conjugate_gradients(&apply, &exact, &r, &mut x_exact, 500, 1e-20);
        let steps_jacobi = conjugate_gradients(&apply, &jacobi, &r, &mut x_jacobi, 500, 1e-20);
        assert!(
            2 * steps_exact < steps_jacobi,
            "{steps_exact} steps against block-Jacobi's {steps_jacobi}"
        );
        let mut residual = vec![0.0; unknowns];
        normal.apply(&x_exact, &mut residual);
        for (k, (got, want)) in residual.iter().zip(&r).enumerate() {
            assert!(
                (got - want).abs() < 1e-8,
                "unknown {k}: {got} against {want}"
            );
        }
    }

    #[test]
    fn frames_joined_all_to_all_keep_the_diagonal_blocks_and_frames_along_a_drift_are_reduced() {
        // Windows between frames `reach` apart at most, on cells near the first.
        let level = |rng: &mut Rng, reach: usize, local: bool| {
            let (nc, nf) = (600, 120);
            let observations: Vec<Observation> = (0..6000)
                .map(|_| {
                    let a = rng.below(nf);
                    let b = (a + 1 + rng.below(reach)) % nf;
                    let cell = if local {
                        (a * nc / nf + rng.below(12)) % nc
                    } else {
                        rng.below(nc)
                    };
                    Observation {
                        pair: 0,
                        cell,
                        frames: [nc + 3 * a, nc + 3 * b],
                        baseline: [rng.range(-0.3, 0.3), rng.range(-0.1, 0.1)],
                        from_a: [rng.range(-2.0, 2.0), rng.range(-1.5, 1.5)],
                        from_b: [rng.range(-2.0, 2.0), rng.range(-1.5, 1.5)],
                        info: [1.0, 0.1, 1.0],
                        shift_m: [0.0, 0.0],
                        weight: 1.0,
                        misfit: 0.0,
                    }
                })
                .collect();
            let frame_of: Vec<[usize; 2]> = observations
                .iter()
                .map(|o| [(o.frames[0] - nc) / 3, (o.frames[1] - nc) / 3])
                .collect();
            let pattern = Pattern::new(nc, nf, &observations, &frame_of);
            let normal = pattern.assemble(&observations, &frame_of, &[], 0.02, 0.1, [2.0; 3]);
            FramesReduced::new(&normal).is_some()
        };
        let mut rng = Rng::new(4);
        assert!(level(&mut rng, 3, true), "a drift's frames are reduced");
        assert!(
            !level(&mut rng, 119, false),
            "all to all fills the factor in"
        );
    }

    /// The assembled normal matrix's product against the windows' own: `Jᵀ W J v` a
    /// window at a time, with the priors and the smoothness.
    #[test]
    fn the_assembled_normal_matrix_gives_the_windows_product() {
        let mut rng = Rng::new(3);
        let (nc, nf, observations, frame_of) = random_level(&mut rng);
        let links: Vec<(usize, usize, f64)> = (0..nc - 1).map(|c| (c, c + 1, 0.7)).collect();
        let (smooth, prior, frame_prior) = (4.0, 0.1, [2.0, 2.0, 5.0]);
        let pattern = Pattern::new(nc, nf, &observations, &frame_of);
        let normal = pattern.assemble(&observations, &frame_of, &links, smooth, prior, frame_prior);
        let unknowns = nc + 3 * nf;
        let v: Vec<f64> = (0..unknowns).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut assembled = vec![0.0; unknowns];
        normal.apply(&v, &mut assembled);
        let mut direct = vec![0.0; unknowns];
        for k in 0..nc {
            direct[k] += prior * v[k];
        }
        for k in nc..unknowns {
            direct[k] += frame_prior[(k - nc) % 3] * v[k];
        }
        for &(a, b, w) in &links {
            let d = smooth * w * (v[a] - v[b]);
            direct[a] += d;
            direct[b] -= d;
        }
        for o in &observations {
            o.add_back(o.predict(&v), &mut direct);
        }
        for (k, (a, d)) in assembled.iter().zip(&direct).enumerate() {
            assert!(
                (a - d).abs() < 1e-9 * (1.0 + d.abs()),
                "unknown {k}: {a} against {d}"
            );
        }
    }
}
