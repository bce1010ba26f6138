//! Reference poses from odometry and anchors (spec §4.2): a planar least-squares problem
//! with one relative-pose residual per consecutive odometry pair and one prior per
//! anchor (heading-free anchors constrain position only), solved by Gauss–Newton with a
//! sparse Cholesky factorisation. No anchor leaves odometry as it is; one gives a rigid
//! alignment.

use crate::error::Warning;
use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::register::Registration;
use crate::survey::{Anchor, Frame, Role, SkippedFrame};
use nalgebra::DVector;
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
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
}

impl Default for AdjustmentNoise {
    fn default() -> Self {
        Self {
            odom_translation: (0.002, 0.01),
            odom_rotation: (0.0005, 0.001),
            anchor_position_m: 0.005,
            anchor_heading_rad: 0.003,
        }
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
    let mut result = ReferencePoses {
        world_from_vehicle: vec![None; frames.len()],
        alignment: Alignment::Odometry,
        anchors_used: 0,
        skipped: Vec::new(),
        warnings: Vec::new(),
        edges: Vec::new(),
        registration: None,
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
    let mut prior_frame: Vec<usize> = Vec::new();
    for (s, state) in states.iter().enumerate() {
        if let Some((i, a)) = state
            .frames
            .iter()
            .find_map(|&i| anchor_of.get(frames[i].frame_id.as_str()).map(|a| (i, a)))
        {
            priors.push((s, [a.pose.x, a.pose.y], a.pose.theta));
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
            }
        })
        .collect();
    let mut state_of: HashMap<usize, usize> = HashMap::new();
    for (s, state) in states.iter().enumerate() {
        for &i in &state.frames {
            state_of.insert(i, s);
        }
    }
    for r in registrations {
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
                sigma: [r.sigma_m, r.sigma_m, r.sigma_rad],
                review: None,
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
        _ => match adjust(&edges, &priors, noise, &mut poses) {
            Ok(alignment) => alignment,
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
    result
}

/// The smallest jump between consecutive states that counts as implausible, metres.
pub const ODOMETRY_JUMP_MIN_M: f64 = 2.0;
/// A jump is implausible when it is also this many times the run's median step.
pub const ODOMETRY_JUMP_MEDIAN_FACTOR: f64 = 20.0;
/// The fastest a survey vehicle drives between two frames (54 km/h): a gap in the
/// frames (the camera paused while the vehicle drove on) allows this much more.
pub const VEHICLE_MAX_SPEED_M_S: f64 = 15.0;
/// The longest run of states that can be an odometry spike.
const SPIKE_MAX_STATES: usize = 3;

/// A run of consecutive states whose odometry leaves its neighbours and comes back.
struct Spike {
    states: std::ops::Range<usize>,
    jump_m: f64,
    limit_m: f64,
}

/// How far odometry may plausibly move between states `a` and `b`:
/// `max(2 m, 20 × the median step) + 15 m/s × the time between them`.
struct JumpLimit<'a> {
    states: &'a [State],
    base_m: f64,
}

impl<'a> JumpLimit<'a> {
    fn new(states: &'a [State]) -> Self {
        let mut steps: Vec<f64> = states
            .windows(2)
            .map(|w| w[0].odom.distance(&w[1].odom))
            .collect();
        let base_m = if steps.is_empty() {
            ODOMETRY_JUMP_MIN_M
        } else {
            let mid = steps.len() / 2;
            let (_, median, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
            ODOMETRY_JUMP_MIN_M.max(ODOMETRY_JUMP_MEDIAN_FACTOR * *median)
        };
        Self { states, base_m }
    }

    fn step(&self, a: usize, b: usize) -> f64 {
        self.states[a].odom.distance(&self.states[b].odom)
    }

    fn limit(&self, a: usize, b: usize) -> f64 {
        let dt = (self.states[b].time_s - self.states[a].time_s).abs();
        self.base_m + VEHICLE_MAX_SPEED_M_S * dt
    }

    fn implausible(&self, a: usize, b: usize) -> bool {
        self.step(a, b) > self.limit(a, b)
    }
}

/// Runs of at most three states entered and left by implausible jumps, while the
/// states on either side of the run are plausibly close: one bad odometry reading (or
/// a few), not a path.
fn odometry_spikes(states: &[State]) -> Vec<Spike> {
    let j = JumpLimit::new(states);
    let spike = |run: std::ops::Range<usize>| {
        // The jump into the run from the state before it (after it, for the first).
        let (a, b) = match run.start {
            0 => (run.end, 0),
            s => (s - 1, s),
        };
        Spike {
            jump_m: j.step(a, b),
            limit_m: j.limit(a, b),
            states: run,
        }
    };
    let mut out = Vec::new();
    let mut s = 1;
    // A first state far from the second, which is near the third.
    if states.len() >= 3 && j.implausible(0, 1) && !j.implausible(1, 2) {
        out.push(spike(0..1));
        s = 2;
    }
    while s < states.len() {
        if !j.implausible(s - 1, s) {
            s += 1;
            continue;
        }
        let found = (s + 1..=(s + SPIKE_MAX_STATES).min(states.len())).find(|&end| {
            // The run is s..end; the state after it (if any) is back near s - 1.
            if end == states.len() {
                end - s == 1
            } else {
                j.implausible(end - 1, end) && !j.implausible(s - 1, end)
            }
        });
        match found {
            Some(end) => {
                out.push(spike(s..end));
                s = end + 1;
            }
            None => s += 1,
        }
    }
    out
}

/// Consecutive states (after spikes are removed) still implausibly far apart.
fn odometry_jumps(states: &[State]) -> Vec<(usize, usize, f64)> {
    let j = JumpLimit::new(states);
    (1..states.len())
        .filter(|&s| j.implausible(s - 1, s))
        .map(|s| (s - 1, s, j.step(s - 1, s)))
        .collect()
}

/// An anchor left out because it disagrees with its neighbours.
struct AnchorOutlier {
    /// Index into the priors.
    prior: usize,
    checked: usize,
    disagreeing: usize,
    /// The worst disagreeing pair's distances, in the world and by odometry.
    world_m: f64,
    odom_m: f64,
}

struct AnchorVerdict {
    outliers: Vec<AnchorOutlier>,
    /// Pairs that disagree where no third anchor can say which one is wrong.
    unresolved: Vec<(usize, usize, f64, f64)>,
}

/// How far two anchors' distance may differ from odometry's: 1 m, plus 10 % of the
/// odometry path between them (percent-level scale error, slip, heading drift).
pub const ANCHOR_TOLERANCE_M: f64 = 1.0;
pub const ANCHOR_TOLERANCE_PER_M: f64 = 0.1;
/// How far two anchors' heading change may differ from odometry's: 0.2 rad plus
/// 0.01 rad per metre of path.
const ANCHOR_HEADING_TOLERANCE: (f64, f64) = (0.2, 0.01);
/// How many anchors on each side (in time) each anchor is checked against.
const ANCHOR_NEIGHBOURS: usize = 2;

/// Anchors that disagree with odometry and most of their neighbouring anchors. Each
/// anchor is compared with up to two anchors before and two after it: their distance
/// (and heading change, where both have one) against odometry's, within the
/// tolerance. The anchor that disagrees with the largest share of its neighbours (more
/// than half, at least two) is left out, and the rest compared again, until none does.
fn anchor_outliers(odom: &[Pose2], priors: &[(usize, [f64; 2], Option<f64>)]) -> AnchorVerdict {
    let mut path = vec![0.0; odom.len()];
    for s in 1..odom.len() {
        path[s] = path[s - 1] + odom[s - 1].distance(&odom[s]);
    }
    let mut order: Vec<usize> = (0..priors.len()).collect();
    order.sort_by_key(|&k| priors[k].0);
    // (world distance, odometry distance) of a disagreeing pair, None if they agree.
    let disagree = |a: usize, b: usize| -> Option<(f64, f64)> {
        let ((sa, pa, ta), (sb, pb, tb)) = (priors[a], priors[b]);
        let world = (pb[0] - pa[0]).hypot(pb[1] - pa[1]);
        let by_odometry = odom[sa].distance(&odom[sb]);
        let travelled = (path[sb] - path[sa]).abs();
        let heading_off = match (ta, tb) {
            (Some(ta), Some(tb)) => {
                let turned = odom[sb].theta - odom[sa].theta;
                angle_diff(tb - ta, turned).abs()
                    > ANCHOR_HEADING_TOLERANCE.0 + ANCHOR_HEADING_TOLERANCE.1 * travelled
            }
            _ => false,
        };
        ((world - by_odometry).abs() > ANCHOR_TOLERANCE_M + ANCHOR_TOLERANCE_PER_M * travelled
            || heading_off)
            .then_some((world, by_odometry))
    };
    let mut outliers = Vec::new();
    loop {
        let mut worst: Option<(f64, AnchorOutlier)> = None;
        for (pos, &k) in order.iter().enumerate() {
            let lo = pos.saturating_sub(ANCHOR_NEIGHBOURS);
            let hi = (pos + ANCHOR_NEIGHBOURS + 1).min(order.len());
            let neighbours = order[lo..hi].iter().filter(|&&j| j != k);
            let (mut checked, mut disagreeing, mut pair) = (0usize, 0usize, (0.0f64, 0.0f64));
            for &j in neighbours {
                checked += 1;
                if let Some((w, o)) = disagree(k, j) {
                    disagreeing += 1;
                    if (w - o).abs() >= (pair.0 - pair.1).abs() {
                        pair = (w, o);
                    }
                }
            }
            if checked < 2 || 2 * disagreeing <= checked {
                continue;
            }
            let share = disagreeing as f64 / checked as f64 + 1e-9 * (pair.0 - pair.1).abs();
            if worst.as_ref().is_none_or(|(w, _)| share > *w) {
                worst = Some((
                    share,
                    AnchorOutlier {
                        prior: k,
                        checked,
                        disagreeing,
                        world_m: pair.0,
                        odom_m: pair.1,
                    },
                ));
            }
        }
        let Some((_, outlier)) = worst else { break };
        order.retain(|&k| k != outlier.prior);
        outliers.push(outlier);
    }
    let unresolved = if order.len() == 2 {
        disagree(order[0], order[1])
            .map(|(w, o)| (order[0], order[1], w, o))
            .into_iter()
            .collect()
    } else {
        Vec::new()
    };
    AnchorVerdict {
        outliers,
        unresolved,
    }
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

/// A relative-pose edge between two states: `b` seen from `a` is `z`.
struct Edge {
    kind: EdgeKind,
    a: usize,
    b: usize,
    z: Pose2,
    /// Standard deviations of the residual's x, y (metres) and heading (radians).
    sigma: [f64; 3],
    review: Option<EdgeReview>,
}

impl Edge {
    /// The residual `[x, y, theta]` in `a`'s frame.
    fn error(&self, a: &Pose2, b: &Pose2) -> [f64; 3] {
        let (s, c) = a.theta.sin_cos();
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        [
            c * dx + s * dy - self.z.x,
            -s * dx + c * dy - self.z.y,
            angle_diff(b.theta - a.theta, self.z.theta),
        ]
    }

    /// Position (metres) and heading (radians) residuals.
    fn residual(&self, a: &Pose2, b: &Pose2) -> (f64, f64) {
        let e = self.error(a, b);
        (e[0].hypot(e[1]), e[2].abs())
    }

    /// The residual in standard deviations (the Mahalanobis norm).
    fn normalised(&self, a: &Pose2, b: &Pose2) -> f64 {
        let e = self.error(a, b);
        e.iter()
            .zip(&self.sigma)
            .map(|(e, s)| (e / s).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// The Cauchy loss' weight of a residual of `r` standard deviations.
fn cauchy_weight(r: f64) -> f64 {
    1.0 / (1.0 + (r / CAUCHY_SCALE).powi(2))
}

/// Iterations of plain least squares before the robust loss weighs the edges.
const PLAIN_ITERATIONS: usize = 3;

#[allow(clippy::needless_range_loop)] // 3×3 block algebra reads best with indices
fn adjust(
    edges: &[Edge],
    priors: &[(usize, [f64; 2], Option<f64>)],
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
        for &(s, p, theta) in priors {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::survey::AnchorPose;

    fn frame(i: usize, odom: Pose2) -> Frame {
        Frame::odometry_only(format!("f{i}"), i as f64, odom)
    }

    /// A curved true path, and odometry with a scale error and a heading bias.
    fn drifting(n: usize) -> (Vec<Pose2>, Vec<Frame>) {
        let mut truth = vec![Pose2::new(5.0, -2.0, 0.3)];
        let mut odom = vec![Pose2::IDENTITY];
        for k in 1..n {
            let step = Pose2::new(0.5, 0.0, 0.01 * ((k as f64) / 10.0).sin());
            truth.push(truth[k - 1] * step);
            let measured = Pose2::new(0.5 * 1.02, 0.0, step.theta + 0.0002);
            odom.push(odom[k - 1] * measured);
        }
        let frames = odom.iter().enumerate().map(|(i, o)| frame(i, *o)).collect();
        (truth, frames)
    }

    /// RMS distance of solved poses from the truth.
    fn rms_error(poses: &[Option<Pose2>], truth: &[Pose2]) -> f64 {
        (poses
            .iter()
            .zip(truth)
            .map(|(p, t)| p.unwrap().distance(t).powi(2))
            .sum::<f64>()
            / truth.len() as f64)
            .sqrt()
    }

    fn anchor(frames: &[Frame], truth: &[Pose2], i: usize, heading: bool) -> Anchor {
        Anchor {
            frame_id: frames[i].frame_id.clone(),
            pose: AnchorPose {
                x: truth[i].x,
                y: truth[i].y,
                theta: heading.then_some(truth[i].theta),
            },
        }
    }

    #[test]
    fn no_anchor_keeps_odometry() {
        let (_, frames) = drifting(20);
        let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
        assert_eq!(r.alignment, Alignment::Odometry);
        assert_eq!(r.world_from_vehicle[7], frames[7].odom);
    }

    #[test]
    fn one_anchor_is_a_rigid_alignment() {
        let (truth, frames) = drifting(20);
        let r = solve_reference_poses(
            &frames,
            &[anchor(&frames, &truth, 5, true)],
            &AdjustmentNoise::default(),
        );
        assert_eq!(r.alignment, Alignment::Rigid);
        let p = r.world_from_vehicle[5].unwrap();
        assert!(p.distance(&truth[5]) < 1e-9 && angle_diff(p.theta, truth[5].theta).abs() < 1e-9);
        // Relative poses are odometry's.
        let rel = r.world_from_vehicle[5]
            .unwrap()
            .between(&r.world_from_vehicle[6].unwrap());
        let odo = frames[5].odom.unwrap().between(&frames[6].odom.unwrap());
        assert!((rel.x - odo.x).abs() < 1e-9 && (rel.theta - odo.theta).abs() < 1e-9);
        // A lone heading-free anchor only translates.
        let r = solve_reference_poses(
            &frames,
            &[anchor(&frames, &truth, 5, false)],
            &AdjustmentNoise::default(),
        );
        let p = r.world_from_vehicle[5].unwrap();
        assert!(p.distance(&truth[5]) < 1e-9);
        assert!(angle_diff(p.theta, frames[5].odom.unwrap().theta).abs() < 1e-12);
    }

    #[test]
    fn several_anchors_spread_the_drift() {
        let (truth, frames) = drifting(400);
        let anchors: Vec<Anchor> = [0, 100, 200, 300, 399]
            .iter()
            .map(|&i| anchor(&frames, &truth, i, i % 200 == 0))
            .collect();
        let rigid = solve_reference_poses(&frames, &anchors[..1], &AdjustmentNoise::default());
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        assert!(
            matches!(r.alignment, Alignment::LeastSquares { .. }),
            "{:?}",
            r.alignment
        );
        let (before, after) = (
            rms_error(&rigid.world_from_vehicle, &truth),
            rms_error(&r.world_from_vehicle, &truth),
        );
        assert!(
            after < 0.1 * before && after < 0.05,
            "rigid {before} m, adjusted {after} m"
        );
        for a in &anchors {
            let i: usize = a.frame_id[1..].parse().unwrap();
            assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.03);
        }
    }

    #[test]
    fn realistic_drift_raises_no_outlier() {
        let (truth, frames) = drifting(400);
        let anchors: Vec<Anchor> = (0..400)
            .step_by(40)
            .map(|i| anchor(&frames, &truth, i, true))
            .collect();
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        assert!(
            r.warnings.is_empty() && r.skipped.is_empty(),
            "{:?}",
            r.warnings
        );
        assert_eq!(r.anchors_used, anchors.len());
    }

    #[test]
    fn an_odometry_spike_is_skipped_as_an_outlier() {
        let (truth, mut frames) = drifting(60);
        for (i, dx) in [(0, 300.0), (10, 1e7), (30, -500.0), (31, -500.0), (59, 1e6)] {
            if let Some(o) = frames[i].odom.as_mut() {
                o.x += dx;
            }
        }
        let anchors = [1, 20, 40, 50].map(|i| anchor(&frames, &truth, i, true));
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        let skipped: Vec<&str> = r.skipped.iter().map(|s| s.frame_id.as_str()).collect();
        assert_eq!(
            skipped,
            ["f0", "f10", "f30", "f31", "f59"],
            "{:?}",
            r.skipped
        );
        assert!(
            r.skipped[1]
                .reason
                .contains("odometry outlier: jumps 10000000"),
            "{}",
            r.skipped[1].reason
        );
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        for i in [9, 11, 29, 32, 58] {
            assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.15);
        }
        assert!(r.world_from_vehicle[10].is_none());
    }

    #[test]
    fn a_gap_in_time_allows_a_longer_step() {
        let (_, mut frames) = drifting(30);
        for (k, f) in frames.iter_mut().enumerate().skip(15) {
            f.time_s = k as f64 + 20.0;
            if let Some(o) = f.odom.as_mut() {
                o.y += 40.0;
            }
        }
        let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
        assert!(
            r.skipped.is_empty() && r.warnings.is_empty(),
            "{:?}",
            r.warnings
        );
    }

    #[test]
    fn a_jump_that_stays_is_warned_about() {
        let (_, mut frames) = drifting(30);
        for f in &mut frames[15..] {
            if let Some(o) = f.odom.as_mut() {
                o.y += 40.0;
            }
        }
        let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
        assert!(r.skipped.is_empty());
        assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
        assert!(
            r.warnings[0].location.contains("`f14` to `f15`"),
            "{}",
            r.warnings[0]
        );
        assert!(
            r.warnings[0].message.contains("40.0 m"),
            "{}",
            r.warnings[0]
        );
    }

    #[test]
    fn an_anchor_far_from_its_neighbours_is_left_out() {
        let (truth, frames) = drifting(200);
        let mut anchors: Vec<Anchor> = [0, 40, 80, 120, 160, 199]
            .iter()
            .map(|&i| anchor(&frames, &truth, i, true))
            .collect();
        anchors[2].pose.y += 1000.0;
        // A heading off by half a turn is as wrong.
        anchors[4].pose.theta = anchors[4].pose.theta.map(|t| t + 3.0);
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        let flagged: Vec<&str> = r.warnings.iter().map(|w| w.location.as_str()).collect();
        assert_eq!(flagged.len(), 2, "{:?}", r.warnings);
        assert!(flagged.contains(&"anchor `f80`") && flagged.contains(&"anchor `f160`"));
        assert!(
            r.warnings
                .iter()
                .all(|w| w.message.contains("left out as an outlier"))
        );
        assert_eq!(r.anchors_used, 4);
        for i in [80, 160] {
            assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.5);
        }
    }

    #[test]
    fn two_anchors_that_disagree_are_both_kept_and_reported() {
        let (truth, frames) = drifting(100);
        let mut anchors = [0, 99].map(|i| anchor(&frames, &truth, i, false));
        anchors[1].pose.x += 300.0;
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        assert_eq!(r.anchors_used, 2);
        assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
        assert!(
            r.warnings[0].message.contains("no other anchor says which"),
            "{}",
            r.warnings[0]
        );
    }

    /// Registrations of each frame with the next, from the truth with a little noise.
    fn registrations(truth: &[Pose2], wrong: Option<usize>) -> Vec<Registration> {
        let mut rng = crate::rng::Rng::new(3);
        (0..truth.len() - 1)
            .map(|k| {
                let z = truth[k].between(&truth[k + 1]);
                let mut z = Pose2::new(z.x + rng.gauss(0.0005), z.y + rng.gauss(0.0005), z.theta);
                if wrong == Some(k) {
                    z.x += 0.2;
                }
                Registration {
                    pair: crate::register::Pair {
                        from: k,
                        to: k + 1,
                        loop_closure: false,
                    },
                    from_from_to: z,
                    sigma_m: 0.0007,
                    sigma_rad: 0.0005,
                    confidence: 0.5,
                    score: 10.0,
                }
            })
            .collect()
    }

    #[test]
    fn registrations_outvote_a_slip_and_a_wrong_edge() {
        let (truth, mut frames) = drifting(120);
        // Wheel slip over frames 50 to 60: odometry reports 60 % of the motion.
        let mut odom = frames[0].odom.unwrap();
        let increments: Vec<Pose2> = frames
            .windows(2)
            .map(|w| w[0].odom.unwrap().between(&w[1].odom.unwrap()))
            .collect();
        for (k, inc) in increments.iter().enumerate() {
            let factor = if (50..60).contains(&k) { 0.6 } else { 1.0 };
            odom = odom * Pose2::new(inc.x * factor, inc.y * factor, inc.theta);
            frames[k + 1].odom = Some(odom);
        }
        let anchors = [0, 40, 80, 119].map(|i| anchor(&frames, &truth, i, true));
        let rms = |r: &ReferencePoses| rms_error(&r.world_from_vehicle, &truth);
        let odometry_only = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        let edges = registrations(&truth, Some(90));
        let r = solve_reference_poses_with(&frames, &anchors, &AdjustmentNoise::default(), &edges);
        let (before, after) = (rms(&odometry_only), rms(&r));
        println!(
            "odometry and anchors {:.1} mm RMS, with registrations {:.2} mm",
            before * 1e3,
            after * 1e3
        );
        assert!(
            before > 0.05,
            "the slip bends the odometry-only map: {before}"
        );
        assert!(after < 0.005, "{after}");
        // The wrong registration and the slipping odometry are the edges that disagree.
        let disagreeing: Vec<&EdgeResidual> = r.edges.iter().filter(|e| e.disagrees()).collect();
        assert!(
            disagreeing
                .iter()
                .any(|e| e.kind == EdgeKind::Registration && e.from == "f90" && e.weight < 0.01)
        );
        assert!(
            disagreeing
                .iter()
                .any(|e| e.kind == EdgeKind::Odometry && e.from == "f55")
        );
        assert!(
            disagreeing
                .iter()
                .all(|e| e.kind == EdgeKind::Odometry || e.from == "f90")
        );
    }

    #[test]
    fn a_reviewer_can_reject_or_force_an_edge() {
        let (truth, frames) = drifting(60);
        let anchors = [0, 59].map(|i| anchor(&frames, &truth, i, true));
        let edges = registrations(&truth, Some(30));
        let key = (EdgeKind::Registration, "f30".to_string(), "f31".to_string());
        let solve = |review: Option<EdgeReview>| {
            let reviews: EdgeReviews = review.map(|r| (key.clone(), r)).into_iter().collect();
            solve_reference_poses_reviewed(
                &frames,
                &anchors,
                &AdjustmentNoise::default(),
                &edges,
                &reviews,
            )
        };
        let (free, rejected, accepted) = (
            solve(None),
            solve(Some(EdgeReview::Rejected)),
            solve(Some(EdgeReview::Accepted)),
        );
        let edge = |r: &ReferencePoses| r.edges.iter().find(|e| e.key() == key).cloned().unwrap();
        assert!(edge(&free).disagrees() && edge(&free).weight < 0.01);
        assert_eq!(
            (edge(&rejected).weight, edge(&rejected).review),
            (0.0, Some(EdgeReview::Rejected))
        );
        assert!(
            !edge(&rejected).disagrees(),
            "a reviewed edge is no longer listed"
        );
        // Forced in at full weight, the wrong edge bends the map by centimetres.
        let (r_free, r_accepted) = (
            rms_error(&free.world_from_vehicle, &truth),
            rms_error(&accepted.world_from_vehicle, &truth),
        );
        assert!(r_accepted > 3.0 * r_free, "{r_free} {r_accepted}");
        assert!(rms_error(&rejected.world_from_vehicle, &truth) < 0.005);
    }

    #[test]
    fn registrations_without_anchors_correct_odometry_in_its_frame() {
        let (truth, frames) = drifting(60);
        let r = solve_reference_poses_with(
            &frames,
            &[],
            &AdjustmentNoise::default(),
            &registrations(&truth, None),
        );
        // The first frame stays where odometry put it; the shape follows the images.
        assert!(
            r.world_from_vehicle[0]
                .unwrap()
                .distance(&frames[0].odom.unwrap())
                < 1e-6
        );
        let start = truth[0].between(&truth[59]);
        let solved = r.world_from_vehicle[0]
            .unwrap()
            .between(&r.world_from_vehicle[59].unwrap());
        assert!(
            start.distance(&solved) < 0.03,
            "{}",
            start.distance(&solved)
        );
    }

    #[test]
    fn cameras_at_one_instant_share_a_pose() {
        let (truth, mut frames) = drifting(10);
        let mut twin = frames[4].clone();
        twin.frame_id = "twin".into();
        twin.camera = 1;
        frames.push(twin);
        let r = solve_reference_poses(
            &frames,
            &[
                anchor(&frames, &truth, 0, true),
                anchor(&frames, &truth, 9, true),
            ],
            &AdjustmentNoise::default(),
        );
        assert_eq!(r.world_from_vehicle[4], r.world_from_vehicle[10]);
    }
}
