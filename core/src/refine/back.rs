//! A refined query placed again on the back (spec §4.3.1): the search maps the query
//! onto the nominal plane, where a back of rock shows it displaced by its own parallax,
//! `(p - c) z / h` from its camera `c`. Where the map has the level's relief, the query
//! is projected onto the back at the refined pose and aligned with the mosaic by
//! Gauss–Newton (translation and turn, gain and bias), which moves the pose by what the
//! parallax had moved it.

use super::RefineLevel;
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::imageio::GrayImage;
use crate::preprocess::{Back, prepare_frame_on_back};

/// Gauss–Newton steps at most.
const STEPS: usize = 8;
/// A step smaller than this (metres, radians) ends the Gauss–Newton: a two-hundredth
/// of a mosaic pixel. The steps shrink about fivefold each (a millimetre, then a
/// fifth, then tens of micrometres): a tighter bound takes one or two more passes over
/// the query's pixels for what no map resolves.
const CONVERGED_M: f64 = 5e-5;
const CONVERGED_RAD: f64 = 5e-6;
/// The Gauss–Newton reads every this many columns of every this many rows of the query
/// on the back: its tens of thousands of pixels fix three unknowns to micrometres, and a
/// quarter of them to a few (the shifts on rock surveys' queries are millimetres).
const SAMPLE_STRIDE: usize = 2;
/// Fewer pixels of the query seen in the mosaic than this, and the pose stays.
const MIN_PIXELS: usize = 2000;
/// A correction beyond this (metres, radians) is not the parallax's: the pose stays.
const MAX_SHIFT_M: f64 = 0.05;
const MAX_TURN_RAD: f64 = 0.01;

/// The pose `world_from_vehicle` of a query refined to `refined` on the plane, moved to
/// where its picture projected onto the level's back matches the mosaic; `None` where
/// the level has no relief or the fit does not hold.
#[allow(clippy::too_many_arguments)]
pub(super) fn on_back(
    level: &RefineLevel,
    resolution_m: f64,
    image: &GrayImage,
    camera: &Camera,
    refined: Pose2,
    window_m: [f64; 2],
    l_patch: u32,
    gamma: f64,
) -> Option<Pose2> {
    let relief = level.relief.as_deref()?;
    let r = resolution_m;
    let table = super::query::cached_table(camera, r * 4.0, window_m);
    let world_from_camera = refined * camera.vehicle_from_camera;
    let query = prepare_frame_on_back(
        image,
        &table,
        &world_from_camera,
        r,
        l_patch,
        gamma,
        None,
        Some(Back {
            relief,
            ceiling_distance_m: camera.ceiling_distance_m,
        }),
        None,
    );
    let mosaic = MosaicView {
        m: &level.layers.m,
        v: &level.layers.v,
        width: level.layers.width as i64,
        height: level.layers.height as i64,
        c0: level.c0,
        q0: level.q0,
    };
    let centre = [world_from_camera.x, world_from_camera.y];
    let qr = query.rect;
    let mut samples: Vec<Sample> = Vec::new();
    for row in (0..qr.height as usize).step_by(SAMPLE_STRIDE) {
        for col in (0..qr.width as usize).step_by(SAMPLE_STRIDE) {
            let k = row * qr.width as usize + col;
            if query.valid[k] != 0 {
                let p =
                    crate::grid::pixel_centre_in_world(qr.c0 + col as i64, qr.q0 + row as i64, r);
                samples.push(Sample {
                    value: query.value[k] as f64,
                    from_centre: [p[0] - centre[0], p[1] - centre[1]],
                });
            }
        }
    }
    let (t, theta) = align(&samples, &mosaic, centre, r)?;
    // world_from_camera' = G * world_from_camera: G turns by θ about the camera and
    // moves it by t.
    let moved_camera = Pose2::new(
        centre[0] + t[0],
        centre[1] + t[1],
        world_from_camera.theta + theta,
    );
    Some(moved_camera * camera.vehicle_from_camera.inverse())
}

/// A query pixel on the back: its value and its place from the camera, world metres.
#[derive(Clone, Copy)]
struct Sample {
    value: f64,
    from_centre: [f64; 2],
}

/// A level's mosaic as the alignment reads it.
struct MosaicView<'a> {
    m: &'a [u8],
    v: &'a [u8],
    width: i64,
    height: i64,
    c0: i64,
    q0: i64,
}

impl MosaicView<'_> {
    /// The mosaic at a global pixel position (column, row), bilinear, and its gradient
    /// along columns and rows, where its four neighbours are valid.
    #[inline(always)]
    fn at(&self, c: f64, q: f64) -> Option<(f64, f64, f64)> {
        let (x, y) = (c - self.c0 as f64, q - self.q0 as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (ix, iy) = (x0 as i64, y0 as i64);
        if ix < 1 || iy < 1 || ix + 2 >= self.width || iy + 2 >= self.height {
            return None;
        }
        let k = (iy * self.width + ix) as usize;
        let w = self.width as usize;
        let (v, m) = (self.v.get(k..k + w + 2)?, self.m.get(k..k + w + 2)?);
        if v[0] == 0 || v[1] == 0 || v[w] == 0 || v[w + 1] == 0 {
            return None;
        }
        let (a, b, c2, d) = (m[0] as f64, m[1] as f64, m[w] as f64, m[w + 1] as f64);
        let (tx, ty) = (x - x0, y - y0);
        let value = (a * (1.0 - tx) + b * tx) * (1.0 - ty) + (c2 * (1.0 - tx) + d * tx) * ty;
        let gx = (b - a) * (1.0 - ty) + (d - c2) * ty;
        let gy = (c2 - a) * (1.0 - tx) + (d - b) * tx;
        Some((value, gx, gy))
    }
}

/// The Gauss–Newton of the query's pixels on the mosaic: the camera's move `t` and turn
/// `θ` about `centre` (with the query's gain and bias against the mosaic each step)
/// that minimise `M(G p) - Q(p)`; `None` where too few pixels land on the mosaic, the
/// normal matrix is singular or the move is beyond the parallax's.
///
/// Each step is one pass over the pixels: the residuals' sums against the Jacobian are
/// expanded in the gain and bias (`Σ J (m - m̄ - g (q - q̄)) = Σ J m - m̄ Σ J - g (Σ J q
/// - q̄ Σ J)`), so no pixel is kept from one pass to the next.
fn align(
    samples: &[Sample],
    mosaic: &MosaicView<'_>,
    centre: [f64; 2],
    r: f64,
) -> Option<([f64; 2], f64)> {
    let (mut t, mut theta) = ([0.0f64; 2], 0.0f64);
    let per_m = 1.0 / r;
    for _ in 0..STEPS {
        let (s, c) = theta.sin_cos();
        // The moved camera in mosaic pixels (column, row), less the half pixel to the
        // pixels' corners.
        let camera_px = [
            (centre[0] + t[0]) * per_m - 0.5,
            -(centre[1] + t[1]) * per_m - 0.5,
        ];
        let mut sums = StepSums::default();
        for sample in samples {
            let [dx, dy] = sample.from_centre;
            // Where the correction puts the pixel, from the moved camera.
            let d = [c * dx - s * dy, s * dx + c * dy];
            let Some((m, gc, gq)) =
                mosaic.at(camera_px[0] + d[0] * per_m, camera_px[1] - d[1] * per_m)
            else {
                continue;
            };
            // The mosaic's gradient in world axes (rows run along -y).
            let (gx, gy) = (gc * per_m, -gq * per_m);
            sums.add(sample.value, m, [gx, gy, -gx * d[1] + gy * d[0]]);
        }
        let step = sums.step()?;
        // Minimising `M(G p) - Q(p)`: the mosaic's picture moves against the residual.
        t = [t[0] - step[0], t[1] - step[1]];
        theta -= step[2];
        if t[0].hypot(t[1]) > MAX_SHIFT_M || theta.abs() > MAX_TURN_RAD {
            return None;
        }
        if step[0].hypot(step[1]) < CONVERGED_M && step[2].abs() < CONVERGED_RAD {
            break;
        }
    }
    Some((t, theta))
}

/// One Gauss–Newton step's sums over the pixels seen: of the query's values `q`, the
/// mosaic's `m` and their products, of the Jacobian rows `J` (its outer products, and
/// against `1`, `m` and `q`).
#[derive(Default)]
struct StepSums {
    n: f64,
    q: f64,
    m: f64,
    qq: f64,
    qm: f64,
    /// `Σ J Jᵀ`, its upper triangle row by row.
    jj: [f64; 6],
    j: [f64; 3],
    jm: [f64; 3],
    jq: [f64; 3],
}

impl StepSums {
    #[inline(always)]
    fn add(&mut self, q: f64, m: f64, j: [f64; 3]) {
        self.n += 1.0;
        self.q += q;
        self.m += m;
        self.qq += q * q;
        self.qm += q * m;
        self.jj[0] += j[0] * j[0];
        self.jj[1] += j[0] * j[1];
        self.jj[2] += j[0] * j[2];
        self.jj[3] += j[1] * j[1];
        self.jj[4] += j[1] * j[2];
        self.jj[5] += j[2] * j[2];
        for (k, &jk) in j.iter().enumerate() {
            self.j[k] += jk;
            self.jm[k] += jk * m;
            self.jq[k] += jk * q;
        }
    }

    /// The step `H⁻¹ Σ J e` for the residuals `e = m - (m̄ + g (q - q̄))` at the query's
    /// least-squares gain `g`; `None` with too few pixels, a flat query or a singular `H`.
    fn step(&self) -> Option<[f64; 3]> {
        if self.n * ((SAMPLE_STRIDE * SAMPLE_STRIDE) as f64) < MIN_PIXELS as f64 {
            return None;
        }
        let (mq, mm) = (self.q / self.n, self.m / self.n);
        let qq = self.qq - self.n * mq * mq;
        let qm = self.qm - self.n * mq * mm;
        if qq <= 0.0 {
            return None;
        }
        let gain = qm / qq;
        let rhs = nalgebra::Vector3::from_fn(|k, _| {
            self.jm[k] - mm * self.j[k] - gain * (self.jq[k] - mq * self.j[k])
        });
        let [a, b, c, d, e, f] = self.jj;
        let h = nalgebra::Matrix3::new(a, b, c, b, d, e, c, e, f);
        let step = h.try_inverse()? * rhs;
        Some([step[0], step[1], step[2]])
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The step as two passes over the pixels kept: the means, the gain, then each
    /// pixel's residual against its Jacobian row.
    fn step_in_two_passes(seen: &[(f64, f64, [f64; 3])]) -> [f64; 3] {
        let n = seen.len() as f64;
        let (mq, mm) = seen
            .iter()
            .fold((0.0, 0.0), |(a, b), s| (a + s.0 / n, b + s.1 / n));
        let (qq, qm) = seen.iter().fold((0.0, 0.0), |(a, b), s| {
            (a + (s.0 - mq).powi(2), b + (s.0 - mq) * (s.1 - mm))
        });
        let gain = qm / qq;
        let mut h = nalgebra::Matrix3::<f64>::zeros();
        let mut rhs = nalgebra::Vector3::<f64>::zeros();
        for &(q, m, j) in seen {
            let e = m - (mm + gain * (q - mq));
            let j = nalgebra::Vector3::from(j);
            h += j * j.transpose();
            rhs += j * e;
        }
        let step = h.try_inverse().unwrap() * rhs;
        [step[0], step[1], step[2]]
    }

    #[test]
    fn one_pass_sums_give_the_two_pass_step() {
        let mut rng = crate::rng::Rng::new(7);
        let seen: Vec<(f64, f64, [f64; 3])> = (0..MIN_PIXELS + 500)
            .map(|_| {
                let q = 20_000.0 + 30_000.0 * rng.uniform();
                let m = 40.0 + 0.004 * q + 9.0 * rng.uniform();
                let j = [0.0; 3].map(|_| 2_000.0 * (rng.uniform() - 0.5));
                (q, m, j)
            })
            .collect();
        let mut sums = StepSums::default();
        for &(q, m, j) in &seen {
            sums.add(q, m, j);
        }
        let (one, two) = (sums.step().unwrap(), step_in_two_passes(&seen));
        for k in 0..3 {
            assert!(
                (one[k] - two[k]).abs() <= 1e-9 * two[k].abs().max(1e-6),
                "{one:?} {two:?}"
            );
        }
        // Too few pixels, or a query without contrast, give no step.
        let mut few = StepSums::default();
        for &(q, m, j) in &seen[..MIN_PIXELS / (SAMPLE_STRIDE * SAMPLE_STRIDE) - 1] {
            few.add(q, m, j);
        }
        assert!(few.step().is_none());
        let mut flat = StepSums::default();
        for &(_, m, j) in &seen {
            flat.add(1000.0, m, j);
        }
        assert!(flat.step().is_none());
    }

    #[test]
    fn the_mosaic_is_read_bilinear_where_its_four_neighbours_are_valid() {
        // m = 3 c + 5 q on a 6 × 5 mosaic whose pixel (3, 2) is not valid.
        let (w, h) = (6usize, 5usize);
        let m: Vec<u8> = (0..w * h)
            .map(|k| (3 * (k % w) + 5 * (k / w)) as u8)
            .collect();
        let mut v = vec![1u8; w * h];
        v[2 * w + 3] = 0;
        let view = MosaicView {
            m: &m,
            v: &v,
            width: w as i64,
            height: h as i64,
            c0: 10,
            q0: 20,
        };
        let (value, gc, gq) = view.at(11.25, 21.5).unwrap();
        assert!((value - (3.0 * 1.25 + 5.0 * 1.5)).abs() < 1e-12, "{value}");
        assert_eq!((gc, gq), (3.0, 5.0));
        // The invalid pixel is a neighbour of (2.5, 1.5), and the edges are out.
        assert!(view.at(12.5, 21.5).is_none());
        assert!(view.at(10.5, 21.5).is_none());
        assert!(view.at(11.5, 23.5).is_none());
    }
}
