//! The least-squares solve itself: relative-pose edges (odometry, registrations) and
//! anchor priors, Gauss–Newton with a sparse Cholesky factorisation, and the Cauchy
//! loss on the edges after a few plain iterations.

use super::{AdjustmentNoise, Alignment, CAUCHY_SCALE, EdgeKind, EdgeReview};
use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::register::{ScaleAt, ScaleKnots};
use nalgebra::{DMatrix, DVector};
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
    /// Where this edge's translation takes its scale (see [`ScaleKnots`]).
    pub(super) scale: Option<ScaleAt>,
}

impl Edge {
    /// The residual `[x, y, theta]` in `a`'s frame.
    pub(super) fn error(&self, a: &Pose2, b: &Pose2) -> [f64; 3] {
        error_against(&self.z, a, b)
    }

    /// Position (metres) and heading (radians) residuals.
    pub(super) fn residual(&self, a: &Pose2, b: &Pose2) -> (f64, f64) {
        let e = self.error(a, b);
        (e[0].hypot(e[1]), e[2].abs())
    }

    /// The residual in standard deviations (the Mahalanobis norm).
    pub(super) fn normalised(&self, a: &Pose2, b: &Pose2) -> f64 {
        normalised(&self.error(a, b), &self.sigma)
    }
}

/// A residual in standard deviations (the Mahalanobis norm).
fn normalised(e: &[f64; 3], sigma: &[f64; 3]) -> f64 {
    e.iter()
        .zip(sigma)
        .map(|(e, s)| (e / s).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The residual `[x, y, theta]` of `b` seen from `a` against `z`, in `a`'s frame.
fn error_against(z: &Pose2, a: &Pose2, b: &Pose2) -> [f64; 3] {
    let (s, c) = a.theta.sin_cos();
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    [
        c * dx + s * dy - z.x,
        -s * dx + c * dy - z.y,
        angle_diff(b.theta - a.theta, z.theta),
    ]
}

/// The odometry's systematic errors the solve estimates with the poses: a scale error
/// of its distances and a heading drift per metre driven (a wheel's radius, a gyro's
/// bias). Both are constant over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct OdometryCalibration {
    /// The true distance is the odometry's times `1 + scale_error`.
    pub scale_error: f64,
    /// The true heading change is the odometry's plus this times the distance driven,
    /// radians per metre.
    pub heading_drift_rad_per_m: f64,
    /// Whether the heading drift was estimated (or held at zero: anchors close
    /// enough hold it better, see [`super::CALIBRATION_MIN_GAP_M`]).
    pub heading_drift_estimated: bool,
}

impl OdometryCalibration {
    /// An odometry step `z` corrected by the calibration.
    pub fn correct(&self, z: &Pose2) -> Pose2 {
        let d = z.x.hypot(z.y);
        Pose2::new(
            z.x * (1.0 + self.scale_error),
            z.y * (1.0 + self.scale_error),
            z.theta + self.heading_drift_rad_per_m * d,
        )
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
    scale_knots: &ScaleKnots,
    poses: &mut [Pose2],
) -> Result<Adjusted, String> {
    let n = poses.len();
    let knots = scale_knots.knots();
    if n == 0 {
        return Ok(Adjusted {
            alignment: Alignment::Odometry,
            calibration: None,
            scales: vec![1.0; knots],
        });
    }
    // The calibration's two unknowns follow the poses' 3 n, and the scale knots follow
    // those.
    let calibrate = noise.odometry_calibration;
    // A drift prior of zero holds the drift at zero: its column is left out.
    let drift_free = calibrate.is_some_and(|[_, drift]| drift > 0.0);
    let dense = if calibrate.is_some() || knots > 0 {
        2 + knots
    } else {
        0
    };
    let unknowns = 3 * n + dense;
    let mut scale_errors = vec![0.0; knots];
    let mut calibration = OdometryCalibration {
        heading_drift_estimated: drift_free,
        ..OdometryCalibration::default()
    };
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
        // The poses' block is sparse and factored; the calibration's two unknowns touch
        // every odometry edge, so their rows (`border`, `corner`) are kept dense and
        // eliminated through the Schur complement instead of filling the factor.
        let mut coo = CooMatrix::new(3 * n, 3 * n);
        let mut border = DMatrix::<f64>::zeros(if dense > 0 { 3 * n } else { 0 }, dense);
        let mut corner = DMatrix::<f64>::zeros(dense, dense);
        let mut g = DVector::<f64>::zeros(unknowns);
        let mut columns: Vec<(usize, [f64; 3])> = Vec::with_capacity(8);
        for edge in edges {
            if edge.review == Some(EdgeReview::Rejected) {
                continue;
            }
            let (a, b) = (poses[edge.a], poses[edge.b]);
            let (s, c) = a.theta.sin_cos();
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let calibrated = calibrate.is_some() && edge.kind == EdgeKind::Odometry;
            let scaled = edge.scale.filter(|a| a.lower < knots && a.upper < knots);
            let z = if calibrated {
                calibration.correct(&edge.z)
            } else if let Some(at) = scaled {
                let k = 1.0 + (1.0 - at.t) * scale_errors[at.lower] + at.t * scale_errors[at.upper];
                Pose2::new(edge.z.x * k, edge.z.y * k, edge.z.theta)
            } else {
                edge.z
            };
            let e = error_against(&z, &a, &b);
            let rho = if robust && edge.review.is_none() {
                cauchy_weight(normalised(&e, &edge.sigma))
            } else {
                1.0
            };
            let w = edge.sigma.map(|s| rho / (s * s));
            // The Jacobian's columns: (xa, ya, tha), (xb, yb, thb), and for odometry
            // the calibration's scale error and heading drift.
            columns.clear();
            columns.extend([
                (3 * edge.a, [-c, s, 0.0]),
                (3 * edge.a + 1, [-s, -c, 0.0]),
                (3 * edge.a + 2, [-s * dx + c * dy, -c * dx - s * dy, -1.0]),
                (3 * edge.b, [c, -s, 0.0]),
                (3 * edge.b + 1, [s, c, 0.0]),
                (3 * edge.b + 2, [0.0, 0.0, 1.0]),
            ]);
            if calibrated {
                columns.push((3 * n, [-edge.z.x, -edge.z.y, 0.0]));
                if drift_free {
                    columns.push((3 * n + 1, [0.0, 0.0, -edge.z.x.hypot(edge.z.y)]));
                }
            }
            if let Some(at) = scaled {
                // One knot twice (an edge at a knot) adds up to its one column.
                for (knot, weight) in [(at.lower, 1.0 - at.t), (at.upper, at.t)] {
                    columns.push((
                        3 * n + 2 + knot,
                        [-weight * edge.z.x, -weight * edge.z.y, 0.0],
                    ));
                }
            }
            for &(i, ci) in &columns {
                g[i] += (0..3).map(|r| ci[r] * w[r] * e[r]).sum::<f64>();
                for &(j, cj) in &columns {
                    let h: f64 = (0..3).map(|r| ci[r] * w[r] * cj[r]).sum();
                    if h == 0.0 {
                        continue;
                    }
                    match (i < 3 * n, j < 3 * n) {
                        (true, true) => coo.push(i, j, h),
                        (true, false) => border[(i, j - 3 * n)] += h,
                        (false, false) => corner[(i - 3 * n, j - 3 * n)] += h,
                        (false, true) => {} // the border's transpose
                    }
                }
            }
        }
        // The calibration's priors: an odometry is calibrated to a few percent and a
        // fraction of a degree per metre, and a run without anchors or registrations
        // to measure it keeps its odometry as it is.
        if let Some([sigma_scale, sigma_drift]) = calibrate {
            let ws = 1.0 / sigma_scale.powi(2);
            g[3 * n] += ws * calibration.scale_error;
            corner[(0, 0)] += ws;
            if drift_free {
                let wd = 1.0 / sigma_drift.powi(2);
                g[3 * n + 1] += wd * calibration.heading_drift_rad_per_m;
                corner[(1, 1)] += wd;
            } else {
                // Nothing touches the held drift: a unit diagonal leaves its step zero.
                corner[(1, 1)] += 1.0;
            }
        } else if dense > 0 {
            // No calibration: nothing touches its two unknowns, their steps are zero.
            corner[(0, 0)] += 1.0;
            corner[(1, 1)] += 1.0;
        }
        let wg = 1.0 / scale_knots.prior_sigma.powi(2);
        for (knot, s) in scale_errors.iter().enumerate() {
            g[3 * n + 2 + knot] += wg * s;
            corner[(2 + knot, 2 + knot)] += wg;
        }
        let wd = 1.0 / scale_knots.step_sigma.powi(2);
        for run in &scale_knots.runs {
            for k in run.start..run.end.saturating_sub(1) {
                let r = scale_errors[k + 1] - scale_errors[k];
                g[3 * n + 2 + k] -= wd * r;
                g[3 * n + 3 + k] += wd * r;
                corner[(2 + k, 2 + k)] += wd;
                corner[(3 + k, 3 + k)] += wd;
                corner[(2 + k, 3 + k)] -= wd;
                corner[(3 + k, 2 + k)] -= wd;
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
        let minus_g_poses = -g.rows(0, 3 * n);
        let mut largest_dense: f64 = 0.0;
        let mut step = chol.solve(&minus_g_poses);
        let mut calibration_step = [0.0; 2];
        if dense > 0 {
            // [A B; Bᵀ C] [δp; δc] = -[g_p; g_c]: δp = y - X δc with y = A⁻¹(-g_p),
            // X = A⁻¹ B, and (C - Bᵀ X) δc = -g_c - Bᵀ y.
            let x = chol.solve(&border);
            let schur = corner - border.transpose() * &x;
            let rhs = -g.rows(3 * n, dense) - border.transpose() * &step;
            // Small inverses are in closed form (the calibration's 2 × 2 alone).
            let delta = schur
                .try_inverse()
                .ok_or("the odometry calibration or the edges' scales are singular")?
                * rhs;
            step -= &x * &delta;
            calibration_step = [delta[0], delta[1]];
            for (knot, s) in scale_errors.iter_mut().enumerate() {
                *s += delta[2 + knot];
            }
            for d in delta.iter().skip(2) {
                largest_dense = largest_dense.max(d.abs());
            }
        }
        let mut largest: f64 = largest_dense;
        for (i, pose) in poses.iter_mut().enumerate() {
            pose.x += step[3 * i];
            pose.y += step[3 * i + 1];
            pose.theta = wrap_angle(pose.theta + step[3 * i + 2]);
            largest = largest
                .max(step[3 * i].abs())
                .max(step[3 * i + 1].abs())
                .max(step[3 * i + 2].abs());
        }
        if calibrate.is_some() {
            calibration.scale_error += calibration_step[0];
            calibration.heading_drift_rad_per_m += calibration_step[1];
            largest = largest
                .max(calibration_step[0].abs())
                .max(calibration_step[1].abs());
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
    Ok(Adjusted {
        alignment: Alignment::LeastSquares {
            iterations,
            rms_anchor_residual_m: rms,
        },
        calibration: calibrate.map(|_| calibration),
        scales: scale_errors.iter().map(|s| 1.0 + s).collect(),
    })
}

/// What [`adjust`] found besides the poses.
pub(super) struct Adjusted {
    pub(super) alignment: Alignment,
    pub(super) calibration: Option<OdometryCalibration>,
    /// Each of the [`ScaleKnots`]' factor `1 + s`.
    pub(super) scales: Vec<f64>,
}
