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
    let layers = &level.layers;
    let (mw, mh) = (layers.width as i64, layers.height as i64);
    // The mosaic at a global pixel position (column, row), bilinear, where its four
    // neighbours are valid.
    let mosaic = |c: f64, q: f64| -> Option<(f64, f64, f64)> {
        let (x, y) = (c - level.c0 as f64, q - level.q0 as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (ix, iy) = (x0 as i64, y0 as i64);
        if ix < 1 || iy < 1 || ix + 2 >= mw || iy + 2 >= mh {
            return None;
        }
        let at = |i: i64, j: i64| -> Option<f64> {
            let k = (j * mw + i) as usize;
            (layers.v[k] != 0).then(|| layers.m[k] as f64)
        };
        let (tx, ty) = (x - x0, y - y0);
        let (a, b) = (at(ix, iy)?, at(ix + 1, iy)?);
        let (c2, d) = (at(ix, iy + 1)?, at(ix + 1, iy + 1)?);
        let value = (a * (1.0 - tx) + b * tx) * (1.0 - ty) + (c2 * (1.0 - tx) + d * tx) * ty;
        let gx = (b - a) * (1.0 - ty) + (d - c2) * ty;
        let gy = (c2 - a) * (1.0 - tx) + (d - b) * tx;
        Some((value, gx, gy))
    };
    let centre = [world_from_camera.x, world_from_camera.y];
    let (mut t, mut theta) = ([0.0f64; 2], 0.0f64);
    let qr = query.rect;
    let mut samples: Vec<(f64, [f64; 2])> = Vec::new();
    for row in 0..qr.height as usize {
        for col in 0..qr.width as usize {
            let k = row * qr.width as usize + col;
            if query.valid[k] != 0 {
                let p =
                    crate::grid::pixel_centre_in_world(qr.c0 + col as i64, qr.q0 + row as i64, r);
                samples.push((query.value[k] as f64, p));
            }
        }
    }
    for _ in 0..STEPS {
        let (s, c) = theta.sin_cos();
        // Each query pixel where the correction puts it, and the mosaic there.
        let mut seen: Vec<(f64, f64, [f64; 2], [f64; 2])> = Vec::with_capacity(samples.len());
        for &(value, p) in &samples {
            let d = [p[0] - centre[0], p[1] - centre[1]];
            let g = [
                centre[0] + t[0] + c * d[0] - s * d[1],
                centre[1] + t[1] + s * d[0] + c * d[1],
            ];
            let Some((m, gc, gq)) = mosaic(g[0] / r - 0.5, -g[1] / r - 0.5) else {
                continue;
            };
            // The mosaic's gradient in world axes (rows run along -y).
            seen.push((
                value,
                m,
                [gc / r, -gq / r],
                [g[0] - centre[0] - t[0], g[1] - centre[1] - t[1]],
            ));
        }
        let used = seen.len();
        if used < MIN_PIXELS {
            return None;
        }
        // Gain and bias of the query against the mosaic, then the residuals' step.
        let n = used as f64;
        let (mq, mm) = seen
            .iter()
            .fold((0.0, 0.0), |(a, b), s| (a + s.0 / n, b + s.1 / n));
        let (qq, qm) = seen.iter().fold((0.0, 0.0), |(a, b), s| {
            (a + (s.0 - mq).powi(2), b + (s.0 - mq) * (s.1 - mm))
        });
        if qq <= 0.0 {
            return None;
        }
        let gain = qm / qq;
        let mut h = nalgebra::Matrix3::<f64>::zeros();
        let mut rhs = nalgebra::Vector3::<f64>::zeros();
        for &(value, m, grad, d) in &seen {
            let e = m - (mm + gain * (value - mq));
            let j = nalgebra::Vector3::new(grad[0], grad[1], -grad[0] * d[1] + grad[1] * d[0]);
            h += j * j.transpose();
            rhs += j * e;
        }
        let step = h.try_inverse()? * rhs;
        // Minimising `M(G p) - Q(p)`: the mosaic's picture moves against the residual.
        t = [t[0] - step[0], t[1] - step[1]];
        theta -= step[2];
        if t[0].hypot(t[1]) > MAX_SHIFT_M || theta.abs() > MAX_TURN_RAD {
            return None;
        }
        if step[0].hypot(step[1]) < 1e-5 && step[2].abs() < 1e-6 {
            break;
        }
    }
    // world_from_camera' = G * world_from_camera: G turns by θ about the camera and
    // moves it by t.
    let moved_camera = Pose2::new(
        centre[0] + t[0],
        centre[1] + t[1],
        world_from_camera.theta + theta,
    );
    Some(moved_camera * camera.vehicle_from_camera.inverse())
}
