//! Direct photometric alignment of two reference frames on the ceiling grid (spec §4.2,
//! v3). Each frame is warped onto the grid once, at its guessed pose, smoothed and made
//! into a pyramid ([`FrameGrids`]); a pair is aligned by inverse-compositional
//! Gauss–Newton over the template frame's pixels of strongest gradient, coarse to fine,
//! with a photometric gain and bias ([`align`]), of a planar affine [`Warp`]. The template's gradients and
//! Jacobians are computed once per frame and its Hessian once per pair and level, so an
//! iteration costs one bilinear sample of the other frame per pixel. Whether the fit is
//! the window's only good explanation is [`rival`]'s question.

use super::affine::AffineMisfit;
use std::borrow::Cow;

mod grids;
mod rival;
mod simd;
mod warp;

use grids::Level;
pub use grids::{FrameGrids, crop_half_m, crop_rect};
pub use rival::{RIVAL_COST_FLOOR, Rival, rival, scan};
pub use warp::Warp;
use warp::{delta_reach, scale_delta};

/// Pyramid levels: the grid's resolution and three coarser by two each.
pub const LEVELS: usize = 4;
/// The least template pixels that must land on the other frame, on each level.
const MIN_PIXELS: [usize; LEVELS] = [2_000, 600, 300, 150];
/// Gauss–Newton iterations at most on each level.
const MAX_ITERATIONS: [usize; LEVELS] = [8, 8, 10, 15];
/// The finest level's iterations stop where a step moves the patch by less than this
/// fraction of a pixel.
const FINE_TOLERANCE_PX: f64 = 0.02;

/// Template pixels per block of the Gauss–Newton sums.
const BLOCK: usize = 256;
/// The entries of a pixel's Jacobian as the sums hold them: the affine warp's eight,
/// the rigid's five and zeros.
const LANES: usize = 8;
/// How many grid samples one independent measurement spans (the smoothing and the
/// warp correlate neighbours, and the pixels of strongest gradient lie together along
/// the ceiling's edges): the residual's variance is scaled by it for honest sigmas.
/// Fitted on rendered flat-back surveys, pinhole and fisheye, where the errors were 2.3
/// times the sigmas with 3; the `register` tests check the ratio stays near 1.
pub const CORRELATED_SAMPLES: f64 = 16.0;

/// What [`align`] found: the warp that takes the template frame's grid onto the image
/// frame's (`template(X) ≈ gain · image(warp(X)) ...` with positions relative to the
/// template's camera), and how well it is determined.
#[derive(Clone, Copy, Debug)]
pub struct Aligned {
    pub warp: Warp,
    /// `image ≈ gain · template + bias` at the warp.
    pub gain: f64,
    pub bias: f64,
    /// Covariance of the warp's rotation (radians) and shift (metres, world axes) about
    /// the template's camera, from the Gauss–Newton Hessian scaled by the residual.
    pub covariance: [[f64; 3]; 3],
    /// The finest level's residual RMS (grey levels).
    pub residual_rms: f64,
    /// The centroid of the pixels used, relative to the template's camera.
    pub centroid: [f64; 2],
    /// Every level converged within its iterations.
    pub converged: bool,
}

/// A warp of the template's positions (world metres about its camera) into the image
/// level's continuous pixel coordinates: `c = a x + b y + c0`, `q = d x + e y + q0`.
#[derive(Clone, Copy)]
struct Placement {
    a: f32,
    b: f32,
    c0: f32,
    d: f32,
    e: f32,
    q0: f32,
}

impl Placement {
    fn new(warp: &Warp, level: &Level, pivot: [f64; 2]) -> Placement {
        let (s, oc, oq) = level.offsets(pivot);
        Placement {
            a: (s * warp.l[0][0]) as f32,
            b: (s * warp.l[0][1]) as f32,
            c0: (s * warp.t[0] + oc) as f32,
            d: (-s * warp.l[1][0]) as f32,
            e: (-s * warp.l[1][1]) as f32,
            q0: (-s * warp.t[1] + oq) as f32,
        }
    }

    #[inline(always)]
    fn sample(&self, level: &Level, x: f32, y: f32) -> Option<f32> {
        level.sample(
            (self.a * x + self.b * y + self.c0) as f64,
            (self.d * x + self.e * y + self.q0) as f64,
        )
    }
}

/// How a fit of the template to the image goes on one level: the template's pixels
/// that land on the image at the level's start (their values, world gradients per
/// metre and positions about the template's camera in metres, each a list as the
/// vector samples read them: the template's own where all of it lands), with their
/// weights.
struct LevelFit<'a> {
    image: &'a Level,
    pivot: [f64; 2],
    t: Cow<'a, [f32]>,
    gx: Cow<'a, [f32]>,
    gy: Cow<'a, [f32]>,
    xs: Cow<'a, [f32]>,
    ys: Cow<'a, [f32]>,
    /// The image's samples at the start, the warp `start`.
    samples: Vec<f32>,
    start: Warp,
    weights: Vec<f32>,
}

impl<'a> LevelFit<'a> {
    /// The template pixels of level `k` (every `stride`th) that land on the image at
    /// `warp`.
    fn new(
        template: &'a FrameGrids,
        image: &'a FrameGrids,
        k: usize,
        warp: &Warp,
        stride: usize,
    ) -> Self {
        let (t, level) = (&template.templates[k], &image.levels[k]);
        let pivot = template.pivot();
        let place = Placement::new(warp, level, pivot);
        let step = stride.max(1);
        let n =
            t.x.len()
                .min(t.y.len())
                .min(t.t.len())
                .min(t.gx.len())
                .min(t.gy.len());
        let strided = |v: &'a [f32]| -> Cow<'a, [f32]> {
            if step == 1 {
                Cow::Borrowed(&v[..n])
            } else {
                Cow::Owned(v[..n].iter().step_by(step).copied().collect())
            }
        };
        let (mut xs, mut ys) = (strided(&t.x), strided(&t.y));
        let (mut tv, mut gx, mut gy) = (strided(&t.t), strided(&t.gx), strided(&t.gy));
        let (mut samples, mut seen) = (vec![0f32; xs.len()], vec![false; xs.len()]);
        simd::sample_many(&place, level, &xs, &ys, &mut samples, &mut seen);
        // Where some pixels fall off the image, the ones that land, in their order.
        if !seen.iter().all(|&s| s) {
            let landing: Vec<usize> = (0..seen.len()).filter(|&k| seen[k]).collect();
            let kept = |v: &[f32]| -> Cow<'a, [f32]> {
                Cow::Owned(landing.iter().map(|&k| v[k]).collect())
            };
            (xs, ys) = (kept(&xs), kept(&ys));
            (tv, gx, gy) = (kept(&tv), kept(&gx), kept(&gy));
            samples = kept(&samples).into_owned();
        }
        let weights = vec![1.0; tv.len()];
        LevelFit {
            image: level,
            pivot,
            t: tv,
            gx,
            gy,
            xs,
            ys,
            samples,
            start: *warp,
            weights,
        }
    }

    /// The pixels' count.
    fn len(&self) -> usize {
        self.t.len()
    }

    /// Huber weights at 1.345 robust sigmas of the residuals `image - (gain T + bias)`
    /// at `warp`.
    fn reweight(&mut self, warp: &Warp, gain: f64, bias: f64) {
        let place = Placement::new(warp, self.image, self.pivot);
        let (gain, bias) = (gain as f32, bias as f32);
        let n = self.len();
        let (mut samples, mut seen) = (vec![0f32; n], vec![false; n]);
        simd::sample_many(
            &place,
            self.image,
            &self.xs,
            &self.ys,
            &mut samples,
            &mut seen,
        );
        let residuals: Vec<f32> = self
            .t
            .iter()
            .zip(&samples)
            .map(|(&t, &s)| s - gain * t - bias)
            .collect();
        // The seen residuals' sizes as their bits, which order them as `total_cmp` does
        // (the sign bit clear): the median by integer comparisons.
        let mut sizes: Vec<u32> = residuals
            .iter()
            .zip(&seen)
            .filter(|(_, seen)| **seen)
            .map(|(e, _)| e.abs().to_bits())
            .collect();
        if sizes.is_empty() {
            return;
        }
        let mid = sizes.len() / 2;
        let (_, median, _) = sizes.select_nth_unstable(mid);
        let k = (1.345 * 1.4826 * f32::from_bits(*median)).max(0.5);
        for ((w, &e), &seen) in self.weights.iter_mut().zip(&residuals).zip(&seen) {
            *w = if seen && e.abs() > k {
                k / e.abs()
            } else {
                1.0
            };
        }
    }

    /// The unit-gain Jacobian of a pixel of value `t` and world gradient `(gx, gy)` at
    /// `(x, y)`: `N - 2` geometric entries (rigid: the turn about the template's camera
    /// and the shift; affine: the linear part row by row and the shift), then the
    /// template's value and 1, and zeros after them: a row's products with one of its
    /// entries are then one vector of [`LANES`], whatever `N`.
    #[inline(always)]
    fn jacobian<const N: usize>(t: f32, gx: f32, gy: f32, x: f32, y: f32) -> [f32; LANES] {
        const { assert!(N == 5 || N == 8) };
        let mut j = [0.0; LANES];
        if N == 5 {
            j[0] = -gx * y + gy * x;
            j[1] = gx;
            j[2] = gy;
        } else {
            j[0] = gx * x;
            j[1] = gx * y;
            j[2] = gy * x;
            j[3] = gy * y;
            j[4] = gx;
            j[5] = gy;
        }
        j[N - 2] = t;
        j[N - 1] = 1.0;
        j
    }

    /// Every pixel's unit-gain Jacobian ([`Self::jacobian`]).
    fn jacobians<const N: usize>(&self) -> Vec<[f32; LANES]> {
        let pixels = self.t.iter().zip(self.gx.iter()).zip(self.gy.iter());
        pixels
            .zip(self.xs.iter().zip(self.ys.iter()))
            .map(|(((&t, &gx), &gy), (&x, &y))| Self::jacobian::<N>(t, gx, gy, x, y))
            .collect()
    }

    /// `Σ w Jᵀ J` over the pixels with their `jacobians`, accumulated in f32 in blocks
    /// of [`BLOCK`] (entry by entry in the pixels' order) and added up in f64.
    fn hessian<const N: usize>(&self, jacobians: &[[f32; LANES]]) -> nalgebra::SMatrix<f64, N, N> {
        crate::cpu::compiled_for_vectors(
            #[inline(always)]
            || {
                let mut h = nalgebra::SMatrix::<f64, N, N>::zeros();
                for (rows, weights) in jacobians.chunks(BLOCK).zip(self.weights.chunks(BLOCK)) {
                    // Whole rows, of which the lower triangle is kept.
                    let mut block = [[0f32; LANES]; N];
                    for (j, &w) in rows.iter().zip(weights) {
                        for (a, sums) in block.iter_mut().enumerate() {
                            let wa = w * j[a];
                            for (s, &jb) in sums.iter_mut().zip(j) {
                                *s += wa * jb;
                            }
                        }
                    }
                    for (a, sums) in block.iter().enumerate() {
                        for (b, &s) in sums.iter().enumerate().take(a + 1) {
                            h[(a, b)] += s as f64;
                        }
                    }
                }
                h.fill_upper_triangle_with_lower_triangle();
                h
            },
        )
    }

    /// `Σ w J e`, `Σ w e²`, `Σ w` and the count over the pixels still on the image, with
    /// their `jacobians`. At the fit's start (`warp` is `start`) the samples are the ones
    /// taken then: every pixel kept lands.
    fn gradient<const N: usize>(
        &self,
        jacobians: &[[f32; LANES]],
        warp: &Warp,
        gain: f64,
        bias: f64,
    ) -> (nalgebra::SVector<f64, N>, f64, f64, usize) {
        let at_start = *warp == self.start;
        let place = Placement::new(warp, self.image, self.pivot);
        let (gain, bias) = (gain as f32, bias as f32);
        crate::cpu::compiled_for_vectors(
            #[inline(always)]
            || {
                let mut g = nalgebra::SVector::<f64, N>::zeros();
                let (mut sum_sq, mut sum_w, mut n) = (0.0, 0.0, 0usize);
                let (mut samples, mut seen) = ([0f32; BLOCK], [false; BLOCK]);
                let blocks = self
                    .t
                    .chunks(BLOCK)
                    .zip(jacobians.chunks(BLOCK))
                    .zip(self.weights.chunks(BLOCK))
                    .zip(self.xs.chunks(BLOCK).zip(self.ys.chunks(BLOCK)));
                for (block_index, (((values, rows), weights), (xs, ys))) in blocks.enumerate() {
                    let (samples, seen) = (&mut samples[..values.len()], &mut seen[..values.len()]);
                    let from = block_index * BLOCK;
                    match self.samples.get(from..from + values.len()) {
                        Some(taken) if at_start => {
                            samples.copy_from_slice(taken);
                            seen.fill(true);
                        }
                        _ => simd::sample_many(&place, self.image, xs, ys, samples, seen),
                    }
                    let mut block = [0f32; LANES];
                    let (mut sq, mut sw) = (0f32, 0f32);
                    for (((&t, j), &w), (&s, &seen)) in values
                        .iter()
                        .zip(rows)
                        .zip(weights)
                        .zip(samples.iter().zip(seen.iter()))
                    {
                        if !seen {
                            continue;
                        }
                        let e = s - gain * t - bias;
                        let we = w * e;
                        for (b, &ja) in block.iter_mut().zip(j) {
                            *b += we * ja;
                        }
                        sq += we * e;
                        sw += w;
                        n += 1;
                    }
                    for (a, &b) in block.iter().enumerate().take(N) {
                        g[a] += b as f64;
                    }
                    sum_sq += sq as f64;
                    sum_w += sw as f64;
                }
                (g, sum_sq, sum_w, n)
            },
        )
    }

    /// Gauss–Newton iterations from `warp` (rigid with `N = 5`, affine with `N = 8`):
    /// the warp, gain and bias, whether it converged, and the inverse of the Hessian
    /// with the residual's variance.
    fn iterate<const N: usize>(
        &self,
        mut warp: Warp,
        mut gain: f64,
        mut bias: f64,
        iterations: usize,
        tolerance_px: f64,
    ) -> Option<Iterated<N>> {
        let jacobians = self.jacobians::<N>();
        let h = self.hessian::<N>(&jacobians);
        let cholesky = h.cholesky()?;
        let tolerance = tolerance_px * self.image.r;
        let reach = 2.0 * self.image.r;
        let mut converged = false;
        let mut last = (0.0, 0.0, 0);
        for _ in 0..iterations {
            let (g, sum_sq, sum_w, n) = self.gradient::<N>(&jacobians, &warp, gain, bias);
            last = (sum_sq, sum_w, n);
            let step = cholesky.solve(&g);
            let geometric = N - 2;
            let inv_gain = 1.0 / gain.max(1e-3);
            let delta = if N == 5 {
                Warp::rigid(step[0] * inv_gain, step[1] * inv_gain, step[2] * inv_gain)
            } else {
                let s = |k: usize| step[k] * inv_gain;
                Warp {
                    l: [[1.0 + s(0), s(1)], [s(2), 1.0 + s(3)]],
                    t: [s(4), s(5)],
                }
            };
            // A step that would move the patch by more than two of the level's pixels
            // is cut to that.
            let moved = delta_reach(&delta);
            let delta = if moved > reach {
                scale_delta(&delta, reach / moved)
            } else {
                delta
            };
            warp = warp.then_after(&delta.inverse()?);
            gain += step[geometric];
            bias += step[geometric + 1];
            if delta_reach(&delta) < tolerance {
                converged = true;
                break;
            }
        }
        let (sum_sq, sum_w, n) = last;
        if n < N + 1 || !(gain.is_finite() && gain > 0.0) {
            return None;
        }
        let variance = sum_sq / (sum_w - N as f64).max(1.0);
        Some(Iterated {
            warp,
            gain,
            bias,
            converged,
            inverse_hessian: cholesky.inverse(),
            variance,
            pixels: n,
        })
    }

    /// The gain and bias that best take the template's values to the image's samples
    /// at the level's start.
    fn photometric(&self) -> Option<(f64, f64)> {
        let (mut n, mut st, mut ss, mut stt, mut sts) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (&t, &s) in self.t.iter().zip(&self.samples) {
            let (tv, sv) = (t as f64, s as f64);
            n += 1.0;
            st += tv;
            ss += sv;
            stt += tv * tv;
            sts += tv * sv;
        }
        let var = stt - st * st / n;
        if n < 10.0 || var <= 1e-9 {
            return None;
        }
        let gain = (sts - st * ss / n) / var;
        Some((gain, (ss - gain * st) / n))
    }

    /// The centroid of the pixels, about the template's camera.
    fn centroid(&self) -> [f64; 2] {
        let n = self.xs.len().max(1) as f64;
        self.xs
            .iter()
            .zip(self.ys.iter())
            .fold([0.0, 0.0], |s, (&x, &y)| {
                [s[0] + x as f64 / n, s[1] + y as f64 / n]
            })
    }
}

struct Iterated<const N: usize> {
    warp: Warp,
    gain: f64,
    bias: f64,
    converged: bool,
    inverse_hessian: nalgebra::SMatrix<f64, N, N>,
    variance: f64,
    pixels: usize,
}

/// Aligns `image` to `template` from `start` (the image's grid at its guessed pose,
/// the template's at its: the identity is the guess), from level `from_level` down to
/// the finest. `None` where too little overlaps or the fit is singular.
pub fn align(
    template: &FrameGrids,
    image: &FrameGrids,
    start: Warp,
    from_level: usize,
) -> Option<Aligned> {
    let mut warp = start;
    let mut photo: Option<(f64, f64)> = None;
    let mut converged = true;
    for k in (0..=from_level.min(LEVELS - 1)).rev() {
        let mut fit = LevelFit::new(template, image, k, &warp, 1);
        if fit.len() < MIN_PIXELS[k] {
            return None;
        }
        let (gain, bias) = match photo {
            Some(p) => p,
            None => fit.photometric()?,
        };
        // The coarser levels only need to bring the finer into its basin.
        let tolerance = if k == 0 { FINE_TOLERANCE_PX } else { 0.05 };
        let mut it = fit.iterate::<5>(warp, gain, bias, MAX_ITERATIONS[k], tolerance)?;
        if k == 0 {
            // Robust on the finest level: Huber weights from the converged residuals.
            fit.reweight(&it.warp, it.gain, it.bias);
            it = fit.iterate::<5>(it.warp, it.gain, it.bias, MAX_ITERATIONS[0], tolerance)?;
        }
        converged &= it.converged;
        warp = it.warp;
        photo = Some((it.gain, it.bias));
        if k == 0 {
            let scale = it.variance * CORRELATED_SAMPLES / (it.gain * it.gain);
            let mut covariance = [[0.0; 3]; 3];
            for (a, row) in covariance.iter_mut().enumerate() {
                for (b, c) in row.iter_mut().enumerate() {
                    *c = it.inverse_hessian[(a, b)] * scale;
                }
            }
            return Some(Aligned {
                warp,
                gain: it.gain,
                bias: it.bias,
                covariance,
                residual_rms: it.variance.sqrt(),
                centroid: fit.centroid(),
                converged,
            });
        }
    }
    None
}

/// Every how many of the finest level's template pixels the affine misfit reads: its
/// eight parameters are as well determined by half of them.
const AFFINE_STRIDE: usize = 2;

/// The affine misfit of the image against the template on the finest level, from the
/// rigid alignment `rigid`: how the image, placed by `rigid`, must be stretched and
/// sheared further to match ([`AffineMisfit`], with `b` the image and `a` the template).
pub fn affine_misfit(
    template: &FrameGrids,
    image: &FrameGrids,
    rigid: &Aligned,
) -> Option<AffineMisfit> {
    let mut fit = LevelFit::new(template, image, 0, &rigid.warp, AFFINE_STRIDE);
    if fit.len() < MIN_PIXELS[0] / AFFINE_STRIDE {
        return None;
    }
    fit.reweight(&rigid.warp, rigid.gain, rigid.bias);
    let it = fit.iterate::<8>(
        rigid.warp,
        rigid.gain,
        rigid.bias,
        MAX_ITERATIONS[0],
        FINE_TOLERANCE_PX,
    )?;
    // The image placed by the rigid fit shows at X what the template shows at
    // `affine⁻¹(rigid(X))`: the misfit `d(X) = affine⁻¹ ∘ rigid (X) - X`.
    let n = it.warp.inverse()?.then_after(&rigid.warp);
    let centre = fit.centroid();
    let (sx, sy) = n.apply(centre[0], centre[1]);
    let pivot = template.pivot();
    let scale = it.variance * CORRELATED_SAMPLES * AFFINE_STRIDE as f64 / (it.gain * it.gain);
    let h = &it.inverse_hessian;
    let sigma_linear = ((h[(0, 0)] + h[(1, 1)] + h[(2, 2)] + h[(3, 3)]) / 4.0 * scale).sqrt();
    let sigma_shift = ((h[(4, 4)] + h[(5, 5)]) / 2.0 * scale).sqrt();
    Some(AffineMisfit {
        centre: [pivot[0] + centre[0], pivot[1] + centre[1]],
        shift: [sx - centre[0], sy - centre[1]],
        linear: [[n.l[0][0] - 1.0, n.l[0][1]], [n.l[1][0], n.l[1][1] - 1.0]],
        sigma_shift,
        sigma_linear,
        pixels: it.pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;
    use crate::grid::PixelRect;
    use crate::preprocess::PreparedFrame;

    /// A smooth random texture on the ceiling, world metres.
    fn texture(x: f64, y: f64) -> f64 {
        let (c, q) = (x / 0.01, -y / 0.01);
        let mut v = 128.0;
        for (k, (fx, fy, ph)) in [
            (0.31, 0.17, 0.3),
            (0.13, -0.29, 1.1),
            (-0.21, 0.23, 2.0),
            (0.07, 0.11, 0.7),
            (0.41, 0.05, 2.9),
            (0.023, 0.031, 0.4),
            (-0.017, 0.041, 1.9),
        ]
        .iter()
        .enumerate()
        {
            v += (26.0 - 3.0 * k as f64) * (fx * c + fy * q + ph).sin();
        }
        v.clamp(0.0, 255.0)
    }

    /// A frame whose grid pixel at world `y` shows the ceiling at `ceiling_from_grid(y)`,
    /// over 5 m × 4 m around `centre`.
    fn prepared(
        centre: [f64; 2],
        ceiling_from_grid: impl Fn([f64; 2]) -> [f64; 2],
    ) -> PreparedFrame {
        let r = 0.01;
        let rect = PixelRect {
            c0: ((centre[0] - 2.5) / r).floor() as i64,
            q0: ((-centre[1] - 2.0) / r).floor() as i64,
            width: 500,
            height: 400,
        };
        let mut value = Vec::with_capacity(500 * 400);
        for q in 0..400 {
            for c in 0..500 {
                let world = [
                    (rect.c0 + c) as f64 * r + 0.5 * r,
                    -((rect.q0 + q) as f64 * r + 0.5 * r),
                ];
                let [x, y] = ceiling_from_grid(world);
                value.push(texture(x, y).round() as u8);
            }
        }
        PreparedFrame {
            rect,
            value,
            valid: vec![1; 500 * 400],
        }
    }

    fn frame(guess: Pose2, truth: Pose2) -> FrameGrids {
        // The grid at the guess shows at `y` the ceiling point `truth · guess⁻¹ · y`.
        let ceiling_from_grid = truth * guess.inverse();
        let p = prepared([guess.x, guess.y], |y| ceiling_from_grid.transform(y));
        FrameGrids::new(&p, guess, 0.01, [4.0, 3.0])
    }

    #[test]
    fn a_known_rigid_offset_is_recovered_from_the_guess() {
        let map_pose = Pose2::new(3.0, 0.2, 0.1);
        let map = frame(map_pose, map_pose);
        for (truth, error) in [
            (Pose2::new(3.5, 0.25, 0.11), [0.03, -0.01, 0.005]),
            (Pose2::new(4.0, 0.1, 0.08), [-0.08, 0.04, -0.012]),
        ] {
            let guess = Pose2::new(
                truth.x + error[0],
                truth.y + error[1],
                truth.theta + error[2],
            );
            let image = frame(guess, truth);
            let aligned = align(&map, &image, Warp::IDENTITY, LEVELS - 1).unwrap();
            assert!(aligned.converged);
            let refined = aligned.warp.in_world(map.pivot()).inverse() * guess;
            let (dx, dy, dt) = (
                refined.x - truth.x,
                refined.y - truth.y,
                crate::geometry::angle_diff(refined.theta, truth.theta),
            );
            println!(
                "error {:.4} mm, {:.4} mm, {:.4} mrad; sigma {:.4} mm; gain {:.3}",
                dx * 1e3,
                dy * 1e3,
                dt * 1e3,
                aligned.covariance[1][1].sqrt() * 1e3,
                aligned.gain
            );
            assert!(dx.hypot(dy) < 2e-5, "{dx} {dy}");
            assert!(dt.abs() < 2e-5, "{dt}");
            assert!((aligned.gain - 1.0).abs() < 0.01);
            // No rival in the window comes as near as the fit (the texture's few waves
            // make it quasi-periodic).
            let cells = scan(&map, &image, &Warp::IDENTITY, guess.theta, [0.3, 0.15]);
            let rival = rival(&map, &image, &cells, &aligned.warp).unwrap();
            assert!(rival.confidence() > 0.15, "{rival:?}");
        }
    }

    #[test]
    fn a_known_affine_misfit_is_recovered() {
        let map_pose = Pose2::new(3.0, 0.2, 0.0);
        let map = frame(map_pose, map_pose);
        // The image's grid shows at y the ceiling at rigid(y) + linear (y - c): the misfit
        // is `-linear` after the rigid part.
        let (lin, centre) = ([[0.002, -0.003], [0.001, -0.0015]], [3.6, 0.25]);
        let truth = Pose2::new(3.6, 0.25, 0.0);
        let guess = Pose2::new(3.62, 0.24, 0.003);
        let rigid = truth * guess.inverse();
        let p = prepared([guess.x, guess.y], |y| {
            let [x, yy] = rigid.transform(y);
            let (dx, dy) = (x - centre[0], yy - centre[1]);
            [
                x + lin[0][0] * dx + lin[0][1] * dy,
                yy + lin[1][0] * dx + lin[1][1] * dy,
            ]
        });
        let image = FrameGrids::new(&p, guess, 0.01, [4.0, 3.0]);
        let aligned = align(&map, &image, Warp::IDENTITY, LEVELS - 1).unwrap();
        let misfit = affine_misfit(&map, &image, &aligned).unwrap();
        // b(x) = a(x + d(x)): d's linear part is the one the image was drawn with,
        // less what the rigid fit took of its rotation.
        let l = misfit.linear;
        let (sym, expected_sym) = (
            [l[0][0], l[1][1], l[0][1] + l[1][0]],
            [lin[0][0], lin[1][1], lin[0][1] + lin[1][0]],
        );
        for (got, want) in sym.iter().zip(expected_sym) {
            assert!((got - want).abs() < 1e-4, "{l:?} against {lin:?}");
        }
        assert!(misfit.sigma_linear > 0.0 && misfit.sigma_linear < 1e-4);
    }

    #[test]
    fn a_periodic_ceiling_gives_no_confident_alignment() {
        // Ribs 25 cm apart along x (over a pattern across them that is not periodic):
        // a shift by a rib fits as well as the truth, and the window holds one.
        let mesh = |p: [f64; 2]| {
            let tau = std::f64::consts::TAU;
            let across = 0.6 + 0.4 * (tau * p[1] / 0.9).sin() * (tau * p[1] / 0.37).cos();
            [p[0], p[1], (tau * p[0] / 0.25).sin() * across]
        };
        let frame = |guess: Pose2, truth: Pose2| {
            let ceiling_from_grid = truth * guess.inverse();
            let mut p = prepared([guess.x, guess.y], |y| ceiling_from_grid.transform(y));
            let r = 0.01;
            for (k, v) in p.value.iter_mut().enumerate() {
                let (c, q) = ((k % 500) as i64 + p.rect.c0, (k / 500) as i64 + p.rect.q0);
                let world = [(c as f64 + 0.5) * r, -((q as f64 + 0.5) * r)];
                let [.., m] = mesh(ceiling_from_grid.transform(world));
                *v = (128.0 + 60.0 * m).round() as u8;
            }
            FrameGrids::new(&p, guess, r, [3.0, 2.2])
        };
        let map_pose = Pose2::new(3.0, 0.2, 0.0);
        let map = frame(map_pose, map_pose);
        for error in [0.0, 0.05, 0.07] {
            let truth = Pose2::new(3.5, 0.2, 0.0);
            let guess = Pose2::new(truth.x + error, truth.y + 0.5 * error, 0.0);
            let image = frame(guess, truth);
            let cells = scan(&map, &image, &Warp::IDENTITY, 0.0, [0.3, 0.15]);
            assert!(!cells.is_empty());
            let aligned = align(&map, &image, cells[0].1, LEVELS - 1).unwrap();
            let rival = rival(&map, &image, &cells, &aligned.warp).unwrap();
            assert!(
                rival.confidence() < 0.15,
                "guess {error} m off: {rival:?}, confidence {}",
                rival.confidence()
            );
        }
    }

    #[test]
    fn too_little_overlap_gives_no_alignment() {
        let map_pose = Pose2::new(3.0, 0.2, 0.0);
        let map = frame(map_pose, map_pose);
        let far = Pose2::new(9.0, 0.2, 0.0);
        assert!(align(&map, &frame(far, far), Warp::IDENTITY, LEVELS - 1).is_none());
    }
}
