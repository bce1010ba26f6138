//! Reference poses from odometry and anchors (spec §4.2): a planar least-squares problem
//! with one relative-pose residual per consecutive odometry pair and one prior per
//! anchor (heading-free anchors constrain position only), solved by Gauss–Newton with a
//! sparse Cholesky factorisation. No anchor leaves odometry as it is; one gives a rigid
//! alignment.

use crate::error::Warning;
use crate::geometry::{Pose2, wrap_angle};
use crate::register::Registration;
use crate::survey::{Anchor, Frame, Role, SkippedFrame};

mod adjust;
mod outliers;

pub use crate::register::{ScaleAt, ScaleKnots};
pub use adjust::OdometryCalibration;
use adjust::{Edge, adjust, cauchy_weight};
pub use outliers::{
    ANCHOR_TOLERANCE_M, ANCHOR_TOLERANCE_PER_M, ODOMETRY_JUMP_MEDIAN_FACTOR, ODOMETRY_JUMP_MIN_M,
    VEHICLE_MAX_SPEED_M_S,
};
use outliers::{anchor_outliers, odometry_jumps, odometry_spikes};
use std::collections::HashMap;

/// How the reference poses were obtained.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Alignment {
    /// No anchors: odometry as it is.
    Odometry,
    /// One anchor (or only one usable): odometry moved rigidly onto it.
    Rigid,
    /// Several anchors: the least-squares adjustment.
    LeastSquares {
        iterations: usize,
        rms_anchor_residual_m: f64,
    },
}

/// Noise model of the adjustment (standard deviations).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdjustmentNoise {
    /// Odometry translation: `base + per_metre * distance`, metres.
    pub odom_translation: (f64, f64),
    /// Odometry rotation: `base + per_metre * distance`, radians.
    pub odom_rotation: (f64, f64),
    pub anchor_position_m: f64,
    pub anchor_heading_rad: f64,
    /// Where set, the solve estimates the odometry's scale error and heading drift
    /// ([`OdometryCalibration`]) with the poses, with these prior standard deviations
    /// (scale error; radians per metre); a drift sigma of zero holds the drift at zero.
    pub odometry_calibration: Option<[f64; 2]>,
}

impl Default for AdjustmentNoise {
    fn default() -> Self {
        Self {
            odom_translation: (0.002, 0.01),
            odom_rotation: (0.0005, 0.001),
            anchor_position_m: 0.005,
            anchor_heading_rad: 0.003,
            odometry_calibration: Some([0.05, 0.002]),
        }
    }
}

/// Anchors further apart than this along the odometry (or a run going this far beyond
/// its first or last anchor) let the odometry's heading drift bend the map between
/// them: the solve then estimates the drift. Closer anchors hold it better than the
/// registrations can measure it (their headings carry the ceiling relief's bias of
/// about 0.02° a metre, as large as a gyro's drift), and estimating it there made the
/// maps of 30 m runs a millimetre or two worse. The odometry's scale error is always
/// estimated: registrations and anchors measure distances without that bias, and an
/// uncalibrated scale pushes a run's ends off its anchors by millimetres.
pub const CALIBRATION_MIN_GAP_M: f64 = 100.0;

/// `noise` with the odometry's heading drift estimated only where two anchors or more
/// leave a stretch of more than [`CALIBRATION_MIN_GAP_M`] of odometry between them or
/// beyond them, and held at zero elsewhere.
fn calibrating(
    noise: &AdjustmentNoise,
    odom: &[Pose2],
    priors: &[(usize, [f64; 2], Option<f64>)],
) -> AdjustmentNoise {
    let mut along = Vec::with_capacity(odom.len());
    let mut total = 0.0;
    for (k, o) in odom.iter().enumerate() {
        if k > 0 {
            total += o.distance(&odom[k - 1]);
        }
        along.push(total);
    }
    let mut anchored: Vec<f64> = priors
        .iter()
        .filter_map(|p| along.get(p.0).copied())
        .collect();
    anchored.sort_by(f64::total_cmp);
    let longest_gap = match (anchored.first(), anchored.last()) {
        (Some(&first), Some(&last)) if anchored.len() >= 2 => anchored
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(first.max(total - last), f64::max),
        _ => 0.0,
    };
    let held = longest_gap <= CALIBRATION_MIN_GAP_M;
    let cal = noise
        .odometry_calibration
        .map(|[scale, drift]| [scale, if held { 0.0 } else { drift }]);
    AdjustmentNoise {
        odometry_calibration: cal,
        ..*noise
    }
}

/// The world pose of every reference frame's vehicle.
#[derive(Clone, Debug)]
pub struct ReferencePoses {
    /// `world_from_vehicle` per frame of the survey (`None` for queries and frames
    /// without a pose).
    pub world_from_vehicle: Vec<Option<Pose2>>,
    pub alignment: Alignment,
    pub anchors_used: usize,
    /// Reference frames with neither odometry nor an anchor with heading.
    pub skipped: Vec<SkippedFrame>,
    pub warnings: Vec<Warning>,
    /// Every odometry and registration edge of the solve, with its residual.
    pub edges: Vec<EdgeResidual>,
    /// What registration did, where it ran.
    pub registration: Option<crate::register::RegistrationSummary>,
    /// What the surveyed markers did, where the survey has any.
    pub markers: Option<crate::markers::MarkerSummary>,
    /// The odometry's scale error and heading drift, where the least squares estimated
    /// them.
    pub odometry_calibration: Option<OdometryCalibration>,
    /// The back's relief per level of the survey's `levels()`, where the build
    /// estimated it (spec §4.3.1); empty: the nominal plane everywhere.
    pub relief: Vec<Option<crate::relief::Relief>>,
    /// What the relief's estimate did, where it ran.
    pub relief_summary: Option<ReliefSummary>,
}

/// What the relief's estimate did, for the build's report.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ReliefSummary {
    /// Cells estimated, over every level.
    pub cells: usize,
    pub cell_m: f64,
    /// The estimated heights' mean over the nominal plane (the scale the anchors and
    /// odometry give the images puts the back there) and their standard deviation
    /// about it, millimetres.
    pub mean_mm: f64,
    pub rms_mm: f64,
    /// Pairs whose relative pose was measured on the back, and the windows compared.
    pub pairs: usize,
    pub windows: usize,
    pub seconds: f64,
    /// Levels whose back is the plane within the estimate's noise, kept on the plane.
    pub plane_levels: usize,
    /// Rounds of the estimate that ran: fewer than three where every level was found
    /// flat on a coarser round's cells.
    pub rounds: usize,
    /// Each level's robust deviation of its heights (1.4826 times the median distance
    /// from their median), millimetres: below 6, the level is kept on the plane.
    pub deviation_mm: Vec<f64>,
}

impl<'a> From<&'a ReferencePoses> for crate::mosaic::FramePoses<'a> {
    fn from(poses: &'a ReferencePoses) -> Self {
        crate::mosaic::FramePoses {
            world_from_vehicle: &poses.world_from_vehicle,
            solve_skipped: &poses.skipped,
            relief: &poses.relief,
        }
    }
}

/// What an edge of the pose solve measured.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum EdgeKind {
    Odometry,
    /// A registration of a frame with one of the next frames of its camera.
    Registration,
    /// A registration of frames of different passes.
    LoopClosure,
}

impl EdgeKind {
    pub fn name(self) -> &'static str {
        match self {
            EdgeKind::Odometry => "odometry",
            EdgeKind::Registration => "registration",
            EdgeKind::LoopClosure => "loop_closure",
        }
    }
}

/// One edge after the solve.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EdgeResidual {
    pub kind: EdgeKind,
    pub from: String,
    pub to: String,
    /// How far the solved poses are from what the edge measured.
    pub residual_mm: f64,
    pub residual_deg: f64,
    /// The residual in the edge's own standard deviations.
    pub normalised: f64,
    /// The weight the robust loss left it, 0 to 1.
    pub weight: f64,
    /// The edge's standard deviations: position (mm), heading (degrees).
    pub sigma_mm: f64,
    pub sigma_deg: f64,
    /// A reviewer's word on it, if any (a rejected edge is left out, weight 0).
    pub review: Option<EdgeReview>,
}

impl EdgeResidual {
    /// Whether the edge disagrees with the rest: more than [`CAUCHY_SCALE`] of its sigmas
    /// off, so the loss left it under half its weight.
    pub fn disagrees(&self) -> bool {
        self.normalised > CAUCHY_SCALE && self.review.is_none()
    }

    /// The key reviews are stored under.
    pub fn key(&self) -> (EdgeKind, String, String) {
        (self.kind, self.from.clone(), self.to.clone())
    }
}

/// A registration's standard deviations along its vehicle `from`'s axes: the
/// position's along the motion and across it, projected (without their correlation).
fn registration_sigma(r: &Registration) -> [f64; 3] {
    let (x, y) = (r.from_from_to.x, r.from_from_to.y);
    let d = x.hypot(y);
    let (along, across) = (r.sigma_m, r.sigma_across_m);
    if d < 1e-9 {
        let either = along.max(across);
        return [either, either, r.sigma_rad];
    }
    let (c, s) = (x / d, y / d);
    [
        (along * along * c * c + across * across * s * s).sqrt(),
        (along * along * s * s + across * across * c * c).sqrt(),
        r.sigma_rad,
    ]
}

/// The Cauchy loss' scale, in an edge's standard deviations: `rho(r) = c²/2 ·
/// ln(1 + (r/c)²)`, weight `1 / (1 + (r/c)²)`. Cauchy rather than Huber because a
/// slipping wheel is wrong by tens of sigmas over many consecutive edges: Huber keeps a
/// constant pull per edge, which many such edges add up to a bend; Cauchy's pull fades.
/// The first iterations are plain least squares (from the odometry-and-anchor guess,
/// where the loss could not yet tell good edges from bad).
pub const CAUCHY_SCALE: f64 = 3.0;

struct State {
    odom: Pose2,
    time_s: f64,
    frames: Vec<usize>,
}

/// Solves the reference poses of `frames` given `anchors`, from odometry alone.
pub fn solve_reference_poses(
    frames: &[Frame],
    anchors: &[Anchor],
    noise: &AdjustmentNoise,
) -> ReferencePoses {
    solve_reference_poses_with(frames, anchors, noise, &[])
}

/// Solves the reference poses of `frames` from odometry, `anchors` and the frames'
/// registrations against each other: one least-squares problem, with a Cauchy loss on
/// the odometry and registration edges so that a slipping wheel or a wrong registration
/// is outvoted rather than bending the map (see [`CAUCHY_SCALE`]).
pub fn solve_reference_poses_with(
    frames: &[Frame],
    anchors: &[Anchor],
    noise: &AdjustmentNoise,
    registrations: &[Registration],
) -> ReferencePoses {
    solve_reference_poses_reviewed(frames, anchors, noise, registrations, &EdgeReviews::new())
}

/// A reviewer's word on an edge of the pose solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeReview {
    /// Left out of the solve.
    Rejected,
    /// Kept at full weight: the robust loss does not down-weight it.
    Accepted,
}

/// Reviews by edge: `(kind, from frame id, to frame id)`.
pub type EdgeReviews = std::collections::BTreeMap<(EdgeKind, String, String), EdgeReview>;

/// [`solve_reference_poses_with`], with a reviewer's rejected and accepted edges.
pub fn solve_reference_poses_reviewed(
    frames: &[Frame],
    anchors: &[Anchor],
    noise: &AdjustmentNoise,
    registrations: &[Registration],
    reviews: &EdgeReviews,
) -> ReferencePoses {
    solve_reference_poses_scaled(
        frames,
        anchors,
        noise,
        registrations,
        reviews,
        &[],
        &ScaleKnots::NONE,
    )
    .0
}

/// [`solve_reference_poses_reviewed`], with each registration's translation scaled
/// where `scale_of` (per registration; `None`: unscaled) puts it between the `knots`,
/// whose factors are estimated with the poses and returned beside them (1 where the
/// solve did not run).
pub fn solve_reference_poses_scaled(
    frames: &[Frame],
    anchors: &[Anchor],
    noise: &AdjustmentNoise,
    registrations: &[Registration],
    reviews: &EdgeReviews,
    scale_of: &[Option<ScaleAt>],
    knots: &ScaleKnots,
) -> (ReferencePoses, Vec<f64>) {
    let mut scales = vec![1.0; knots.knots()];
    let mut result = ReferencePoses {
        world_from_vehicle: vec![None; frames.len()],
        alignment: Alignment::Odometry,
        anchors_used: 0,
        skipped: Vec::new(),
        warnings: Vec::new(),
        edges: Vec::new(),
        registration: None,
        markers: None,
        odometry_calibration: None,
        relief: Vec::new(),
        relief_summary: None,
    };
    let anchor_of: HashMap<&str, &Anchor> =
        anchors.iter().map(|a| (a.frame_id.as_str(), a)).collect();

    // Vehicle states: reference frames with odometry, one state per distinct
    // (time, odometry) so that several cameras at one instant share a pose.
    let mut order: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].role == Role::Reference)
        .collect();
    order.sort_by(|&a, &b| frames[a].time_s.total_cmp(&frames[b].time_s));
    let mut states: Vec<State> = Vec::new();
    let mut state_key: HashMap<(u64, u64, u64, u64), usize> = HashMap::new();
    for &i in &order {
        let f = &frames[i];
        match f.odom {
            Some(odom) => {
                let key = (
                    f.time_s.to_bits(),
                    odom.x.to_bits(),
                    odom.y.to_bits(),
                    odom.theta.to_bits(),
                );
                let s = *state_key.entry(key).or_insert_with(|| {
                    states.push(State {
                        odom,
                        time_s: f.time_s,
                        frames: Vec::new(),
                    });
                    states.len() - 1
                });
                states[s].frames.push(i);
            }
            None => match anchor_of.get(f.frame_id.as_str()).map(|a| a.pose) {
                Some(crate::survey::AnchorPose {
                    x,
                    y,
                    theta: Some(theta),
                }) => {
                    result.world_from_vehicle[i] = Some(Pose2::new(x, y, theta));
                    result.anchors_used += 1;
                }
                _ => result.skipped.push(SkippedFrame {
                    frame_id: f.frame_id.clone(),
                    reason: "no odometry and no anchor with a heading".into(),
                }),
            },
        }
    }

    // Odometry that leaves its neighbours and comes back is an outlier, not a path.
    for run in odometry_spikes(&states) {
        for s in run.states.clone() {
            for &i in &states[s].frames {
                result.skipped.push(SkippedFrame {
                    frame_id: frames[i].frame_id.clone(),
                    reason: format!(
                        "odometry outlier: jumps {:.1} m away from its neighbours and back (limit {:.1} m)",
                        run.jump_m, run.limit_m
                    ),
                });
            }
        }
    }
    let outlying: std::collections::HashSet<&str> =
        result.skipped.iter().map(|s| s.frame_id.as_str()).collect();
    let kept: Vec<State> = states
        .into_iter()
        .filter(|s| {
            !s.frames
                .iter()
                .any(|&i| outlying.contains(frames[i].frame_id.as_str()))
        })
        .collect();
    let states = kept;
    for (a, b, step) in odometry_jumps(&states) {
        result.warnings.push(Warning {
            location: format!("frames `{}` to `{}`", frames[states[a].frames[0]].frame_id, frames[states[b].frames[0]].frame_id),
            message: format!("odometry jumps {step:.1} m between consecutive frames and stays there: check the odometry"),
        });
    }

    // Anchors on states.
    let mut priors: Vec<(usize, [f64; 2], Option<f64>)> = Vec::new();
    let mut prior_sigmas: Vec<Option<[f64; 2]>> = Vec::new();
    let mut prior_frame: Vec<usize> = Vec::new();
    for (s, state) in states.iter().enumerate() {
        if let Some((i, a)) = state
            .frames
            .iter()
            .find_map(|&i| anchor_of.get(frames[i].frame_id.as_str()).map(|a| (i, a)))
        {
            priors.push((s, [a.pose.x, a.pose.y], a.pose.theta));
            prior_sigmas.push(a.sigma);
            prior_frame.push(i);
        }
    }
    let odom: Vec<Pose2> = states.iter().map(|s| s.odom).collect();
    let verdict = anchor_outliers(&odom, &priors);
    for o in &verdict.outliers {
        result.warnings.push(Warning {
            location: format!("anchor `{}`", frames[prior_frame[o.prior]].frame_id),
            message: format!(
                "disagrees with odometry and {} of its {} neighbouring anchors (worst: {:.1} m apart, odometry says {:.1} m): left out as an outlier",
                o.disagreeing, o.checked, o.world_m, o.odom_m
            ),
        });
    }
    for &(a, b, world_m, odom_m) in &verdict.unresolved {
        result.warnings.push(Warning {
            location: format!(
                "anchors `{}` and `{}`",
                frames[prior_frame[a]].frame_id,
                frames[prior_frame[b]].frame_id
            ),
            message: format!(
                "are {world_m:.1} m apart but odometry puts them {odom_m:.1} m apart, and no other anchor says which is wrong"
            ),
        });
    }
    let left_out: std::collections::HashSet<usize> =
        verdict.outliers.iter().map(|o| o.prior).collect();
    let prior_sigmas: Vec<Option<[f64; 2]>> = prior_sigmas
        .into_iter()
        .enumerate()
        .filter(|(k, _)| !left_out.contains(k))
        .map(|(_, p)| p)
        .collect();
    let priors: Vec<(usize, [f64; 2], Option<f64>)> = priors
        .into_iter()
        .enumerate()
        .filter(|(k, _)| !left_out.contains(k))
        .map(|(_, p)| p)
        .collect();
    result.anchors_used += priors.len();

    let mut poses = rigid_alignment(&odom, &priors)
        .map(|t| odom.iter().map(|o| t * *o).collect())
        .unwrap_or_else(|| odom.clone());
    if priors.len() >= 2 {
        piecewise_initial_guess(&odom, &priors, &mut poses);
    }
    // The edges: odometry between consecutive states, registrations between theirs.
    let mut edges: Vec<Edge> = odom
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let z = w[0].between(&w[1]);
            let d = z.x.hypot(z.y);
            let st = noise.odom_translation.0 + noise.odom_translation.1 * d;
            let sr = noise.odom_rotation.0 + noise.odom_rotation.1 * d;
            Edge {
                kind: EdgeKind::Odometry,
                a: k,
                b: k + 1,
                z,
                sigma: [st, st, sr],
                review: None,
                scale: None,
            }
        })
        .collect();
    let mut state_of: HashMap<usize, usize> = HashMap::new();
    for (s, state) in states.iter().enumerate() {
        for &i in &state.frames {
            state_of.insert(i, s);
        }
    }
    for (k, r) in registrations.iter().enumerate() {
        if let (Some(&a), Some(&b)) = (state_of.get(&r.pair.from), state_of.get(&r.pair.to))
            && a != b
        {
            // The registration relates vehicles, as the states are.
            edges.push(Edge {
                kind: if r.pair.loop_closure {
                    EdgeKind::LoopClosure
                } else {
                    EdgeKind::Registration
                },
                a,
                b,
                z: r.from_from_to,
                sigma: registration_sigma(r),
                review: None,
                scale: scale_of.get(k).copied().flatten(),
            });
        }
    }
    let frame_of = |s: usize| frames[states[s].frames[0]].frame_id.clone();
    for e in &mut edges {
        e.review = reviews
            .get(&(e.kind, frame_of(e.a), frame_of(e.b)))
            .copied();
    }
    let registered = edges.len() > odom.len().saturating_sub(1) || !reviews.is_empty();
    result.alignment = match priors.len() {
        0 if !registered => Alignment::Odometry,
        1 if !registered => Alignment::Rigid,
        _ => match adjust(
            &edges,
            &priors,
            &prior_sigmas,
            &calibrating(noise, &odom, &priors),
            knots,
            &mut poses,
        ) {
            Ok(adjust::Adjusted {
                alignment,
                calibration,
                scales: fitted,
            }) => {
                scales = fitted;
                // The registrations' residuals are reported against their scaled
                // lengths.
                for e in edges.iter_mut() {
                    if let Some(at) = e.scale {
                        let k = at.factor(&scales);
                        e.z = Pose2::new(e.z.x * k, e.z.y * k, e.z.theta);
                    }
                }
                // The odometry edges' residuals are reported against the calibrated
                // odometry the poses were solved with.
                if let Some(k) = calibration {
                    for e in edges.iter_mut().filter(|e| e.kind == EdgeKind::Odometry) {
                        e.z = k.correct(&e.z);
                    }
                }
                result.odometry_calibration = calibration;
                alignment
            }
            Err(message) => {
                result.warnings.push(Warning {
                    location: "anchors".into(),
                    message: format!("{message}; using the rigid alignment"),
                });
                poses = rigid_alignment(&odom, &priors)
                    .map(|t| odom.iter().map(|o| t * *o).collect())
                    .unwrap_or_else(|| odom.clone());
                Alignment::Rigid
            }
        },
    };
    result.edges = edges
        .iter()
        .map(|e| {
            let (t, r) = e.residual(&poses[e.a], &poses[e.b]);
            let normalised = e.normalised(&poses[e.a], &poses[e.b]);
            EdgeResidual {
                kind: e.kind,
                from: frame_of(e.a),
                to: frame_of(e.b),
                residual_mm: t * 1e3,
                residual_deg: r.to_degrees(),
                normalised,
                weight: match e.review {
                    Some(EdgeReview::Rejected) => 0.0,
                    Some(EdgeReview::Accepted) => 1.0,
                    None => cauchy_weight(normalised),
                },
                sigma_mm: e.sigma[0] * 1e3,
                sigma_deg: e.sigma[2].to_degrees(),
                review: e.review,
            }
        })
        .collect();
    for (state, pose) in states.iter().zip(&poses) {
        for &i in &state.frames {
            result.world_from_vehicle[i] = Some(pose.normalized());
        }
    }
    (result, scales)
}

/// The rigid transform `world_from_odom` that best puts the anchored states on their
/// anchors: through the first anchor with a heading, or by a 2-D Procrustes fit of
/// positions, or a translation for a lone heading-free anchor.
fn rigid_alignment(odom: &[Pose2], priors: &[(usize, [f64; 2], Option<f64>)]) -> Option<Pose2> {
    if let Some(&(s, p, Some(theta))) = priors.iter().find(|p| p.2.is_some()) {
        return Some(Pose2::new(p[0], p[1], theta) * odom[s].inverse());
    }
    match priors {
        [] => None,
        [(s, p, _)] => Some(Pose2::new(p[0] - odom[*s].x, p[1] - odom[*s].y, 0.0)),
        _ => {
            let n = priors.len() as f64;
            let (mut ca, mut cb) = ([0.0; 2], [0.0; 2]);
            for &(s, p, _) in priors {
                ca = [ca[0] + odom[s].x / n, ca[1] + odom[s].y / n];
                cb = [cb[0] + p[0] / n, cb[1] + p[1] / n];
            }
            let (mut sxx, mut sxy) = (0.0, 0.0);
            for &(s, p, _) in priors {
                let a = [odom[s].x - ca[0], odom[s].y - ca[1]];
                let b = [p[0] - cb[0], p[1] - cb[1]];
                sxx += a[0] * b[0] + a[1] * b[1];
                sxy += a[0] * b[1] - a[1] * b[0];
            }
            let theta = sxy.atan2(sxx);
            let rotated = Pose2::new(0.0, 0.0, theta).transform(ca);
            Some(Pose2::new(cb[0] - rotated[0], cb[1] - rotated[1], theta))
        }
    }
}

/// A starting point close to the solution even after long drift: each stretch of
/// odometry between consecutive anchors is turned and moved so that its chord runs
/// from one anchor to the next; the stretches before the first and after the last
/// anchor follow their neighbour.
fn piecewise_initial_guess(
    odom: &[Pose2],
    priors: &[(usize, [f64; 2], Option<f64>)],
    poses: &mut [Pose2],
) {
    let mut sorted: Vec<(usize, [f64; 2])> = priors.iter().map(|&(s, p, _)| (s, p)).collect();
    sorted.sort_by_key(|&(s, _)| s);
    sorted.dedup_by_key(|&mut (s, _)| s);
    if sorted.len() < 2 {
        return;
    }
    let transform_for = |k: usize| -> Pose2 {
        let ((sa, pa), (sb, pb)) = (sorted[k], sorted[k + 1]);
        let (oa, ob) = (odom[sa], odom[sb]);
        let chord_odom = (ob.y - oa.y).atan2(ob.x - oa.x);
        let chord_world = (pb[1] - pa[1]).atan2(pb[0] - pa[0]);
        let short =
            (ob.x - oa.x).hypot(ob.y - oa.y) < 1e-6 || (pb[0] - pa[0]).hypot(pb[1] - pa[1]) < 1e-6;
        let phi = if short {
            0.0
        } else {
            wrap_angle(chord_world - chord_odom)
        };
        // world_from_odom: rotate by phi about oa, then move oa onto pa.
        let rotated = Pose2::new(0.0, 0.0, phi).transform([oa.x, oa.y]);
        Pose2::new(pa[0] - rotated[0], pa[1] - rotated[1], phi)
    };
    let segments = sorted.len() - 1;
    for (i, pose) in poses.iter_mut().enumerate() {
        let k = sorted
            .partition_point(|&(s, _)| s <= i)
            .saturating_sub(1)
            .min(segments - 1);
        *pose = transform_for(k) * odom[i];
    }
}

#[cfg(test)]
mod tests;
