//! The least-squares solve itself: relative-pose edges (odometry, registrations) and
//! anchor priors, Gauss–Newton with a sparse Cholesky factorisation, and the Cauchy
//! loss on the edges after a few plain iterations.

use super::{AdjustmentNoise, Alignment, CAUCHY_SCALE, EdgeKind, EdgeReview};
use crate::geometry::{Pose2, angle_diff, wrap_angle};
use nalgebra::DVector;
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};

/// A relative-pose edge between two states: `b` seen from `a` is `z`.
pub(super) struct Edge {
    pub(super) kind: EdgeKind,
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) z: Pose2,
    /// Standard deviations of the residual's x, y (metres) and heading (radians).
    pub(super) sigma: [f64; 3],
    pub(super) review: Option<EdgeReview>,
}

impl Edge {
    /// The residual `[x, y, theta]` in `a`'s frame.
    pub(super) fn error(&self, a: &Pose2, b: &Pose2) -> [f64; 3] {
        let (s, c) = a.theta.sin_cos();
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        [
            c * dx + s * dy - self.z.x,
            -s * dx + c * dy - self.z.y,
            angle_diff(b.theta - a.theta, self.z.theta),
        ]
    }

    /// Position (metres) and heading (radians) residuals.
    pub(super) fn residual(&self, a: &Pose2, b: &Pose2) -> (f64, f64) {
        let e = self.error(a, b);
        (e[0].hypot(e[1]), e[2].abs())
    }

    /// The residual in standard deviations (the Mahalanobis norm).
    pub(super) fn normalised(&self, a: &Pose2, b: &Pose2) -> f64 {
        let e = self.error(a, b);
        e.iter()
            .zip(&self.sigma)
            .map(|(e, s)| (e / s).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// The Cauchy loss' weight of a residual of `r` standard deviations.
pub(super) fn cauchy_weight(r: f64) -> f64 {
    1.0 / (1.0 + (r / CAUCHY_SCALE).powi(2))
}

/// Iterations of plain least squares before the robust loss weighs the edges.
const PLAIN_ITERATIONS: usize = 3;

#[allow(clippy::needless_range_loop)] // 3×3 block algebra reads best with indices
pub(super) fn adjust(
    edges: &[Edge],
    priors: &[(usize, [f64; 2], Option<f64>)],
    prior_sigmas: &[Option<[f64; 2]>],
    noise: &AdjustmentNoise,
    poses: &mut [Pose2],
) -> Result<Alignment, String> {
    let n = poses.len();
    if n == 0 {
        return Ok(Alignment::Odometry);
    }
    // Without an anchor with a heading, the first state keeps its guessed heading (and,
    // without any anchor, its position): the gauge the edges leave free.
    let gauge = poses[0];
    let fix_heading = !priors.iter().any(|p| p.2.is_some());
    let fix_position = priors.is_empty();
    let robust_edges = edges.len() > n.saturating_sub(1);
    let mut iterations = 0;
    for iteration in 0..40 {
        iterations += 1;
        let robust = robust_edges && iteration >= PLAIN_ITERATIONS;
        let mut coo = CooMatrix::new(3 * n, 3 * n);
        let mut g = DVector::<f64>::zeros(3 * n);
        for edge in edges {
            if edge.review == Some(EdgeReview::Rejected) {
                continue;
            }
            let (a, b) = (poses[edge.a], poses[edge.b]);
            let (s, c) = a.theta.sin_cos();
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let e = edge.error(&a, &b);
            let rho = if robust && edge.review.is_none() {
                cauchy_weight(edge.normalised(&a, &b))
            } else {
                1.0
            };
            let w = edge.sigma.map(|s| rho / (s * s));
            // Jacobians w.r.t. (xa, ya, tha) and (xb, yb, thb).
            let ja = [
                [-c, -s, -s * dx + c * dy],
                [s, -c, -c * dx - s * dy],
                [0.0, 0.0, -1.0],
            ];
            let jb = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
            let blocks = [(3 * edge.a, &ja), (3 * edge.b, &jb)];
            for &(ri, ji) in &blocks {
                for p in 0..3 {
                    let mut grad = 0.0;
                    for r in 0..3 {
                        grad += ji[r][p] * w[r] * e[r];
                    }
                    g[ri + p] += grad;
                    for &(rj, jj) in &blocks {
                        for q in 0..3 {
                            let mut h = 0.0;
                            for r in 0..3 {
                                h += ji[r][p] * w[r] * jj[r][q];
                            }
                            if h != 0.0 {
                                coo.push(ri + p, rj + q, h);
                            }
                        }
                    }
                }
            }
        }
        // Anchor priors.
        let wp = 1.0 / noise.anchor_position_m.powi(2);
        let wh = 1.0 / noise.anchor_heading_rad.powi(2);
        for (k, &(s, p, theta)) in priors.iter().enumerate() {
            let [sp, sh] = prior_sigmas
                .get(k)
                .copied()
                .flatten()
                .unwrap_or([noise.anchor_position_m, noise.anchor_heading_rad]);
            let (wp, wh) = (1.0 / (sp * sp), 1.0 / (sh * sh));
            let pose = poses[s];
            g[3 * s] += wp * (pose.x - p[0]);
            g[3 * s + 1] += wp * (pose.y - p[1]);
            coo.push(3 * s, 3 * s, wp);
            coo.push(3 * s + 1, 3 * s + 1, wp);
            if let Some(t) = theta {
                g[3 * s + 2] += wh * angle_diff(pose.theta, t);
                coo.push(3 * s + 2, 3 * s + 2, wh);
            }
        }
        if fix_heading {
            g[2] += wh * angle_diff(poses[0].theta, gauge.theta);
            coo.push(2, 2, wh);
        }
        if fix_position {
            g[0] += wp * (poses[0].x - gauge.x);
            g[1] += wp * (poses[0].y - gauge.y);
            coo.push(0, 0, wp);
            coo.push(1, 1, wp);
        }
        // A whisper of damping keeps gauge-free directions (collinear heading-free
        // anchors) solvable without moving anything measurable.
        for i in 0..3 * n {
            coo.push(i, i, 1e-6);
        }
        let h = CscMatrix::from(&coo);
        let chol = CscCholesky::factor(&h)
            .map_err(|e| format!("the anchor adjustment is singular ({e:?})"))?;
        let step = chol.solve(&(-g));
        let mut largest: f64 = 0.0;
        for (i, pose) in poses.iter_mut().enumerate() {
            pose.x += step[3 * i];
            pose.y += step[3 * i + 1];
            pose.theta = wrap_angle(pose.theta + step[3 * i + 2]);
            largest = largest
                .max(step[3 * i].abs())
                .max(step[3 * i + 1].abs())
                .max(step[3 * i + 2].abs());
        }
        if !largest.is_finite() {
            return Err("the anchor adjustment diverged".into());
        }
        if largest < 1e-7 && (robust || !robust_edges) {
            break;
        }
    }
    let rms = if priors.is_empty() {
        0.0
    } else {
        (priors
            .iter()
            .map(|&(s, p, _)| (poses[s].x - p[0]).powi(2) + (poses[s].y - p[1]).powi(2))
            .sum::<f64>()
            / priors.len() as f64)
            .sqrt()
    };
    Ok(Alignment::LeastSquares {
        iterations,
        rms_anchor_residual_m: rms,
    })
}
