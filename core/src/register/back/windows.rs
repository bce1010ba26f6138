//! The relief's measurements: the registered pairs' frames projected onto the back
//! found so far, and each cell's window tracked from one frame of a pair to the other
//! by Lucas–Kanade (translation, gain and bias), with its information matrix.

use crate::geometry::Pose2;
use crate::preprocess::{Back, PreparedFrame, ProjectionTable, prepare_frame_on_back};
use crate::register::Pair;
use crate::relief::Relief;
use crate::survey::Survey;
use rayon::prelude::*;
use std::collections::HashMap;

/// The part of each frame compared (forward, left), metres: a pinhole frame's
/// footprint, the middle of a fisheye's (whose far field sees the back at grazing
/// angles through few pixels, at the cost of most of the work).
const WINDOW_M: [f64; 2] = [6.0, 4.5];

/// A window's gradient energy per pixel below this (grey levels², patch-normalised
/// frames) is featureless: it measures no shift.
const MIN_TEXTURE: f64 = 2.0;

/// One window's measured shift of a pair: frame `to`'s picture of the cell is at the
/// cell plus `shift_m` in frame `from`'s (world metres), with its information matrix.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    pub(super) cell: u32,
    pub(super) position: [f64; 2],
    pub(super) shift_m: [f64; 2],
    /// `[xx, xy, yy]`, 1/m².
    pub(super) info: [f64; 3],
    /// The shift per metre of height here: the cameras' baseline over their distance
    /// `h + z0` to the back so far.
    pub(super) baseline: [f64; 2],
}

/// A pair's windows and what the parallax of its cameras is per metre of height.
pub(super) struct PairWindows {
    pub(super) pair_index: usize,
    pub(super) centre: [f64; 2],
    /// The two cameras' positions, world.
    pub(super) cameras: [[f64; 2]; 2],
    pub(super) windows: Vec<Window>,
}

/// Every frame of a pair, patch-normalised on the back of `reliefs`, at `px_m`.
pub(super) fn prepare_frames(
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
            let image = survey.frame_image(frame).ok()?;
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
pub(super) fn measure_pair(
    pair_index: usize,
    from: &(PreparedFrame, Pose2, f64),
    to: &(PreparedFrame, Pose2, f64),
    relief: &Relief,
    px_m: f64,
    tracker: &mut Tracker,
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
                let Some((shift, info)) = track_window(tracker, a, b, pc, pq, half) else {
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

/// A tracker's buffers, kept from one window to the next (a pair has hundreds).
#[derive(Default)]
pub(super) struct Tracker {
    around: Vec<f64>,
    /// The template, its gradients and `1` where an entry is a pixel of the window, each
    /// at `side + 1` a row as `under` is, the extra column `0`: the steps' sums run over
    /// the entries flat, four lanes at a time.
    t: Vec<f64>,
    gx: Vec<f64>,
    gy: Vec<f64>,
    mask: Vec<f64>,
    under: Vec<f64>,
}

/// Lanes of the tracker's sums: four `f64` a vector under AVX2, the same additions in
/// the same order in the plain build (whose lanes [`add_lanes`] adds pairwise).
pub(super) const LANES: usize = 4;

/// Lucas–Kanade (inverse compositional, translation, gain and bias per window) of the
/// window of `2 half + 1` pixels centred on global pixel `(pc, pq)` of `a`, in `b`:
/// the shift (columns, rows) that carries `a`'s window onto `b`'s picture of it and its
/// information matrix `[cc, cq, qq]` in pixels; `None` where it is featureless, not
/// wholly seen, or does not converge.
fn track_window(
    tracker: &mut Tracker,
    a: &PreparedFrame,
    b: &PreparedFrame,
    pc: i64,
    pq: i64,
    half: i64,
) -> Option<([f64; 2], [f64; 3])> {
    crate::cpu::compiled_for_vectors(
        #[inline(always)]
        || track_window_impl(tracker, a, b, pc, pq, half),
    )
}

/// Sums over the entries `0..len` of `f(k)`, entry `k`'s `S` terms, lane by lane: entry
/// `k` of the first `len - len % LANES` into lane `k % LANES`, the lanes added pairwise
/// at the end and the rest after, in order.
#[inline(always)]
fn lane_sums<const S: usize>(len: usize, f: impl Fn(usize) -> [f64; S]) -> [f64; S] {
    let mut acc = [[0.0f64; LANES]; S];
    let steps = len / LANES;
    for step in 0..steps {
        let terms: [[f64; S]; LANES] = std::array::from_fn(|lane| f(step * LANES + lane));
        for (s, a) in acc.iter_mut().enumerate() {
            for lane in 0..LANES {
                a[lane] += terms[lane][s];
            }
        }
    }
    let mut sums = acc.map(add_lanes);
    for k in steps * LANES..len {
        for (sum, term) in sums.iter_mut().zip(f(k)) {
            *sum += term;
        }
    }
    sums
}

/// A step's sums over the window's entries (see [`track_window_impl`]): with `v` the
/// bilinear sample of `under` (`wide` a row) at entry `k` with weights `w`, `[Σ m v, Σ m
/// v², Σ v t, Σ v gx, Σ v gy]`, in the lanes' order of [`lane_sums`]; the template's
/// four slices have one length `len`, `under` at least `len + wide + 1` entries.
/// [`super::simd::step_sums`] chooses this or its vector kernel.
#[inline(always)]
pub(super) fn step_sums_scalar(
    under: &[f64],
    wide: usize,
    [t, gx, gy, mask]: [&[f64]; 4],
    [w00, w10, w01, w11]: [f64; 4],
) -> [f64; 5] {
    let len = t.len();
    let steps = len / LANES;
    fn quads(s: &[f64], steps: usize) -> &[[f64; LANES]] {
        &s.as_chunks::<LANES>().0[..steps]
    }
    let (top, top_next) = (quads(under, steps), quads(&under[1..], steps));
    let (bottom, bottom_next) = (
        quads(&under[wide..], steps),
        quads(&under[wide + 1..], steps),
    );
    let (t4, gx4, gy4, m4) = (
        quads(t, steps),
        quads(gx, steps),
        quads(gy, steps),
        quads(mask, steps),
    );
    let mut acc = [[0.0f64; LANES]; 5];
    for i in 0..steps {
        let (a, b, c, d) = (&top[i], &top_next[i], &bottom[i], &bottom_next[i]);
        for lane in 0..LANES {
            let v = w00 * a[lane] + w10 * b[lane] + w01 * c[lane] + w11 * d[lane];
            let seen = m4[i][lane] * v;
            acc[0][lane] += seen;
            acc[1][lane] += seen * v;
            acc[2][lane] += v * t4[i][lane];
            acc[3][lane] += v * gx4[i][lane];
            acc[4][lane] += v * gy4[i][lane];
        }
    }
    let mut sums = acc.map(add_lanes);
    step_sums_rest(
        under,
        wide,
        [t, gx, gy, mask],
        [w00, w10, w01, w11],
        steps * LANES,
        &mut sums,
    );
    sums
}

/// The lanes of a sum added pairwise, the order both builds of the tracker's sums take.
#[inline(always)]
pub(super) fn add_lanes(a: [f64; LANES]) -> f64 {
    (a[0] + a[1]) + (a[2] + a[3])
}

/// [`step_sums_scalar`]'s terms of the entries `from..` (those after the last whole
/// step of lanes), added in order into `sums`.
#[inline(always)]
pub(super) fn step_sums_rest(
    under: &[f64],
    wide: usize,
    [t, gx, gy, mask]: [&[f64]; 4],
    [w00, w10, w01, w11]: [f64; 4],
    from: usize,
    sums: &mut [f64; 5],
) {
    for k in from..t.len() {
        let v =
            w00 * under[k] + w10 * under[k + 1] + w01 * under[k + wide] + w11 * under[k + wide + 1];
        let seen = mask[k] * v;
        for (sum, term) in sums
            .iter_mut()
            .zip([seen, seen * v, v * t[k], v * gx[k], v * gy[k]])
        {
            *sum += term;
        }
    }
}

/// [`track_window`], inlined into the vector build.
#[inline(always)]
fn track_window_impl(
    tracker: &mut Tracker,
    a: &PreparedFrame,
    b: &PreparedFrame,
    pc: i64,
    pq: i64,
    half: i64,
) -> Option<([f64; 2], [f64; 3])> {
    let Tracker {
        around,
        t,
        gx,
        gy,
        mask,
        under,
    } = tracker;
    let side = (2 * half + 1) as usize;
    let nf = (side * side) as f64;
    // The window and a pixel around it, every pixel of it that is read seen (the
    // corners are not read).
    block_into(
        a,
        pc - half - 1,
        pq - half - 1,
        side + 2,
        Corners::Unread,
        around,
    )?;
    let around_wide = side + 2;
    // The template's entries at `b`'s rows' stride: `wide` a row, the last column
    // padding; the last row's padding is not read.
    let wide = side + 1;
    let len = side * wide - 1;
    // Every entry but the padding is written below and the padding stays zero (the
    // mask is the window's shape): buffers of the last window's size are taken as they
    // are.
    if mask.len() != len {
        for buffer in [&mut *t, &mut *gx, &mut *gy, &mut *mask] {
            buffer.clear();
            buffer.resize(len, 0.0);
        }
        for (k, m) in mask.iter_mut().enumerate() {
            *m = if k % wide == side { 0.0 } else { 1.0 };
        }
    }
    for y in 0..side {
        let (up, row, down) = (
            &around[y * around_wide..(y + 1) * around_wide],
            &around[(y + 1) * around_wide..(y + 2) * around_wide],
            &around[(y + 2) * around_wide..(y + 3) * around_wide],
        );
        let k = y * wide;
        let (ty, gxy, gyy) = (
            &mut t[k..k + side],
            &mut gx[k..k + side],
            &mut gy[k..k + side],
        );
        for x in 0..side {
            ty[x] = row[x + 1];
            gxy[x] = (row[x + 2] - row[x]) / 2.0;
            gyy[x] = (down[x + 1] - up[x + 1]) / 2.0;
        }
    }
    // The template's sums: what the steps' right-hand sides and residuals need of it,
    // so that a step is one pass over the picture under the window. The grey levels
    // and their half differences are whole and half numbers, so these sums are exact,
    // and so are the template's own less its mean that follow from them.
    let [sum_t, sum_tt, hxx, hxy, hyy, s_gx, s_gy, sum_gxt, sum_gyt] = lane_sums(len, |k| {
        let (tk, gxk, gyk) = (t[k], gx[k], gy[k]);
        [
            tk,
            tk * tk,
            gxk * gxk,
            gxk * gyk,
            gyk * gyk,
            gxk,
            gyk,
            gxk * tk,
            gyk * tk,
        ]
    });
    let mean_t = sum_t / nf;
    // With `t` less its mean: `Σ t = 0`, `Σ t² = Σ t² - mean Σ t`, `Σ g t = Σ g t - mean
    // Σ g`.
    let s_tt = sum_tt - mean_t * sum_t;
    let (s_gxt, s_gyt) = (sum_gxt - mean_t * s_gx, sum_gyt - mean_t * s_gy);
    let var_t = s_tt / nf;
    let det = hxx * hyy - hxy * hxy;
    let trace = hxx + hyy;
    let min_eig = trace / 2.0 - ((trace / 2.0).powi(2) - det).max(0.0).sqrt();
    if !(min_eig / nf > MIN_TEXTURE && var_t > 1.0 && det > 0.0) {
        return None;
    }
    let mut s = [0.0f64, 0.0];
    let mut residual_var = f64::INFINITY;
    // `b`'s pixels under the window at the last whole shift: it moves a pixel now and
    // then, not every step.
    let mut under_at: Option<(i64, i64)> = None;
    for _ in 0..10 {
        // `b` sampled at the window shifted by `s`, bilinear, and summed against the
        // template in the same pass: `e = (j - mean_j) gain - t`, whose products with
        // the gradients and with itself follow from these sums.
        let (fc, fq) = (s[0].floor(), s[1].floor());
        let (tc, tq) = (s[0] - fc, s[1] - fq);
        let (oc, oq) = (fc as i64, fq as i64);
        if under_at != Some((oc, oq)) {
            block_into(
                b,
                pc - half + oc,
                pq - half + oq,
                wide,
                Corners::Read,
                under,
            )?;
            under_at = Some((oc, oq));
        }
        let (w00, w10) = ((1.0 - tc) * (1.0 - tq), tc * (1.0 - tq));
        let (w01, w11) = ((1.0 - tc) * tq, tc * tq);
        // Entry `k`'s four neighbours in `b` are `k`, `k + 1`, `k + wide`, `k + wide +
        // 1` of `under` (`wide` × `wide`, so the last entry read is its last).
        let [s_j, s_jj, s_jt, s_gxj, s_gyj] = super::simd::step_sums(
            under,
            wide,
            [&t[..len], &gx[..len], &gy[..len], &mask[..len]],
            [w00, w10, w01, w11],
        );
        let mean_j = s_j / nf;
        let var_j = s_jj / nf - mean_j * mean_j;
        if var_j <= 1e-9 {
            return None;
        }
        let gain = (var_t / var_j).sqrt();
        let bx = gain * (s_gxj - mean_j * s_gx) - s_gxt;
        let by = gain * (s_gyj - mean_j * s_gy) - s_gyt;
        // `Σ v (t - mean_t)`, the template less its mean summing to nothing.
        let s_jt = s_jt - mean_t * s_j;
        let sq = gain * gain * nf * var_j - 2.0 * gain * s_jt + s_tt;
        residual_var = sq.max(0.0) / (nf - 2.0);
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

/// Whether a block's four corner pixels are read (and must be seen).
#[derive(Clone, Copy, PartialEq)]
enum Corners {
    Read,
    Unread,
}

/// The `side` × `side` pixels of `f` from global pixel `(c0, q0)`, row by row, into
/// `out`; `None` where the block reaches outside the frame or a pixel read is unseen
/// (the corners are not looked at where they are [`Corners::Unread`]).
#[inline(always)]
fn block_into(
    f: &PreparedFrame,
    c0: i64,
    q0: i64,
    side: usize,
    corners: Corners,
    out: &mut Vec<f64>,
) -> Option<()> {
    let (x0, y0) = (c0 - f.rect.c0, q0 - f.rect.q0);
    let (w, h) = (f.rect.width as i64, f.rect.height as i64);
    if side < 2 || x0 < 0 || y0 < 0 || x0 + side as i64 > w || y0 + side as i64 > h {
        return None;
    }
    out.resize(side * side, 0.0);
    for (y, row) in out.chunks_exact_mut(side).enumerate() {
        let start = (y0 as usize + y) * w as usize + x0 as usize;
        let (value, valid) = (
            f.value.get(start..start + side)?,
            f.valid.get(start..start + side)?,
        );
        let edge = corners == Corners::Unread && (y == 0 || y == side - 1);
        let looked_at = if edge { &valid[1..side - 1] } else { valid };
        if looked_at
            .iter()
            .fold(1u8, |all, &ok| all & u8::from(ok != 0))
            == 0
        {
            return None;
        }
        for (o, &v) in row.iter_mut().zip(value) {
            *o = f64::from(v);
        }
    }
    Some(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::grid::PixelRect;

    /// A smooth texture of a few sinusoids, shifted by `(dc, dq)` pixels, with a gain and
    /// a bias, on a 64 × 64 frame at global pixel `(c0, q0)`.
    fn frame(c0: i64, q0: i64, dc: f64, dq: f64, gain: f64, bias: f64) -> PreparedFrame {
        let side = 64;
        let mut value = Vec::with_capacity(side * side);
        for y in 0..side {
            for x in 0..side {
                let (c, q) = ((c0 + x as i64) as f64 - dc, (q0 + y as i64) as f64 - dq);
                let v = 40.0 * (0.41 * c + 0.23 * q).sin()
                    + 30.0 * (0.19 * c - 0.47 * q).cos()
                    + 20.0 * (0.61 * c + 0.37 * q).sin();
                value.push((128.0 + bias + gain * v).round().clamp(0.0, 255.0) as u8);
            }
        }
        PreparedFrame {
            rect: PixelRect {
                c0,
                q0,
                width: side as u32,
                height: side as u32,
            },
            value,
            valid: vec![1; side * side],
        }
    }

    #[test]
    fn a_window_is_tracked_to_its_shift_whatever_the_gain_and_bias() {
        let a = frame(100, 200, 0.0, 0.0, 1.0, 0.0);
        let mut tracker = Tracker::default();
        // The fine round's windows (7 pixels) a fraction of a pixel off, the coarse
        // rounds' (13) up to a few pixels.
        for (dc, dq, half, within) in [
            (0.0, 0.0, 3, 0.005),
            (0.3, -0.6, 3, 0.06),
            (0.0, 0.0, 6, 0.005),
            (0.3, -0.6, 6, 0.02),
            (-1.4, 0.8, 6, 0.02),
            (2.2, 1.7, 6, 0.03),
        ] {
            // `b` sees the texture shifted and brighter, with more contrast.
            let b = frame(90, 195, dc, dq, 1.4, 12.0);
            let (shift, info) = track_window(&mut tracker, &a, &b, 130, 230, half).unwrap();
            assert!(
                (shift[0] - dc).abs() < within && (shift[1] - dq).abs() < within,
                "half {half}: {shift:?} for ({dc}, {dq})"
            );
            assert!(info[0] > 0.0 && info[2] > 0.0 && info[0] * info[2] > info[1] * info[1]);
        }
        // Featureless, or reaching an unseen pixel: no shift.
        let mut grey = frame(90, 195, 0.0, 0.0, 0.0, 0.0);
        assert!(track_window(&mut tracker, &a, &grey, 130, 230, 3).is_none());
        grey = frame(90, 195, 0.0, 0.0, 1.4, 12.0);
        let at = (230 - 195) * 64 + (131 - 90);
        grey.valid[at as usize] = 0;
        assert!(track_window(&mut tracker, &a, &grey, 130, 230, 3).is_none());
    }
}
