//! Registration of reference frames against each other on the ceiling plane (spec
//! §4.2, v2). Pairs of frames whose footprints overlap (the next frames of the same
//! camera, and frames of other passes over the same ceiling) are registered directly:
//! each frame is prepared once in its own vehicle's frame, and a pair is aligned by
//! [`direct`] from its seed (`pair`), with the refinement's exhaustive search as the
//! fallback where the seed is far off; `survey` registers a survey's pairs, taking
//! those a [`RegistrationStore`] remembers ([`store`]). Where switched on, the camera's flat field is divided
//! out of the frames first (`flat_field`), and the heading refined by the two frames'
//! affine misfit ([`affine`]). Each confident registration is a relative-pose edge with
//! standard deviations from the alignment's Hessian; a featureless or ambiguous pair
//! gives no edge.

use crate::geometry::Pose2;
use crate::survey::Survey;
use std::collections::HashMap;

pub mod affine;
pub mod back;
pub mod direct;
mod flat_field;
mod pair;
mod pairs;
pub mod relief;
pub mod store;
mod survey;

pub use pair::{FrameMap, no_match_in_vehicle, register, register_near};
pub use pairs::candidate_pairs;
pub use store::RegistrationStore;
pub use survey::{SEED_STEP_M, SEED_STEP_RAD, register_pairs, seed_of};

/// Two reference frames to register, by index into the survey's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pair {
    pub from: usize,
    pub to: usize,
    /// Frames of different passes (not the next frames of one camera).
    pub loop_closure: bool,
}

/// A registration: the relative pose of two frames' vehicles, and how well the images
/// determine it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Registration {
    pub pair: Pair,
    /// `from_from_to`: the vehicle of `to` in the frame of the vehicle of `from`.
    pub from_from_to: Pose2,
    /// Standard deviation of the position along the motion and across it, metres, and
    /// of the heading, radians. A registration on the plane is never surer along than
    /// across (its along sigma holds the back's depth); an edge on the back may be.
    pub sigma_m: f64,
    pub sigma_across_m: f64,
    pub sigma_rad: f64,
    pub confidence: f64,
    pub score: f64,
    /// How much farther the ceiling is over `to`'s footprint than over `from`'s, read
    /// from the affine misfit's stretch along the motion (with `register.relief`).
    pub depth_step: Option<DepthStep>,
}

/// Knots of a scale along the survey's path that registration edges' translations take,
/// `1 + s` at each knot and linear between two, with each knot's `s` estimated with the
/// poses (prior standard deviation `prior_sigma`): where the edges' lengths rest on a
/// depth known only to a fraction of a percent, the anchors and the odometry say how
/// long each stretch is and the edges its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleKnots {
    /// The knots in runs along each path, in order.
    pub runs: Vec<std::ops::Range<usize>>,
    /// Each knot's `s` has this prior standard deviation about 0.
    pub prior_sigma: f64,
    /// And the step of `s` from one knot of a run to the next this one.
    pub step_sigma: f64,
}

impl ScaleKnots {
    pub const NONE: ScaleKnots = ScaleKnots {
        runs: Vec::new(),
        prior_sigma: 1.0,
        step_sigma: 1.0,
    };

    /// How many knots there are.
    pub fn knots(&self) -> usize {
        self.runs.iter().map(|r| r.end).max().unwrap_or(0)
    }
}

/// Where an edge takes its scale: `t` of the way from knot `lower` to knot `upper`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleAt {
    pub lower: usize,
    pub upper: usize,
    pub t: f64,
}

impl ScaleAt {
    /// The scale here, from the knots' factors `1 + s` (1 past their end).
    pub fn factor(&self, factors: &[f64]) -> f64 {
        let at = |k: usize| factors.get(k).copied().unwrap_or(1.0);
        (1.0 - self.t) * at(self.lower) + self.t * at(self.upper)
    }
}

/// The change of the ceiling's depth between two registered frames' footprints: where
/// the back is not the plane the mosaic assumes, the apparent motion on the plane is
/// the camera's scaled by `h / Z`, and the misfit's stretch along it is `-(Z_to -
/// Z_from) / h`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthStep {
    /// `Z_to - Z_from`, metres.
    pub metres: f64,
    pub sigma_m: f64,
}

/// What [`register`] measured of one pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Registered {
    pub from_from_to: Pose2,
    pub sigma_m: f64,
    pub sigma_across_m: f64,
    pub sigma_rad: f64,
    pub confidence: f64,
    pub score: f64,
    pub depth_step: Option<DepthStep>,
    /// The guess was far off: the exhaustive search found the fit.
    pub searched: bool,
    /// The fit's own standard deviations along the motion and across it (metres) and
    /// of the heading (radians), from its Hessian and residual, before the floors.
    pub fit_sigma: [f64; 3],
}

/// A pair that gave no edge, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Unregistered {
    pub pair: Pair,
    pub reason: String,
}

/// Every pair's outcome.
#[derive(Clone, Debug, Default)]
pub struct RegistrationReport {
    pub edges: Vec<Registration>,
    pub failed: Vec<Unregistered>,
    pub seconds: f64,
    /// Pairs whose outcome was taken from the store, not registered.
    pub remembered: usize,
}

/// No registration's position is trusted below this standard deviation.
pub const SIGMA_FLOOR_M: f64 = 0.000_2;
/// No registration's heading, the rigid fit's or the one the affine misfit turns, is
/// trusted below this: on the photograph surveys
/// the turned headings' errors have about 0.06 mrad standard deviation with a relief of
/// centimetres and 0.03 mrad without, where the misfit's own sigma says 0.02.
pub const TURN_SIGMA_FLOOR_RAD: f64 = 0.000_1;
/// And not below this fraction of the distance between the two frames: where the
/// ceiling is not a plane (relief of centimetres), the apparent motion on the assumed
/// plane is off by up to a few tenths of a percent.
pub const SIGMA_PER_M: f64 = 0.005;

/// The central part of a frame that is registered (forward, left), metres: narrower
/// than a pinhole's footprint, whose far field (the lens' strongest distortion, the
/// coarsest ground per camera pixel) biased the fits (see [`direct`]).
pub const REGISTER_PATCH_M: [f64; 2] = [3.0, 2.2];

/// What registration did, for the build's report.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RegistrationSummary {
    pub pairs: usize,
    pub edges: usize,
    pub loop_closures: usize,
    /// Pairs that gave no edge, by reason (featureless, ambiguous, window edge, ...).
    pub failed: std::collections::BTreeMap<String, usize>,
    pub seconds: f64,
    /// Wall time per pair on all cores, milliseconds (the remembered pairs count).
    pub ms_per_pair: f64,
    /// Pairs taken from the registrations a previous build remembered.
    pub remembered: usize,
}

/// The report's summary of a registration run.
pub fn summarise(pairs: &[Pair], report: &RegistrationReport) -> RegistrationSummary {
    let mut failed = std::collections::BTreeMap::new();
    for f in &report.failed {
        // The reason without its numbers, so like reasons count together.
        let kind = f.reason.split(':').next().unwrap_or(&f.reason).to_string();
        *failed.entry(kind).or_insert(0) += 1;
    }
    RegistrationSummary {
        pairs: pairs.len(),
        edges: report.edges.len(),
        loop_closures: report.edges.iter().filter(|e| e.pair.loop_closure).count(),
        failed,
        seconds: report.seconds,
        ms_per_pair: if pairs.is_empty() {
            0.0
        } else {
            report.seconds * 1e3 / pairs.len() as f64
        },
        remembered: report.remembered,
    }
}

/// Runs of at least three consecutive frames (of one camera) that registered to none of
/// their neighbours: there odometry alone places the map, and the build says so.
pub fn unregistered_stretches(
    survey: &Survey,
    pairs: &[Pair],
    report: &RegistrationReport,
) -> Vec<crate::error::Warning> {
    let mut registered: std::collections::HashSet<usize> = Default::default();
    for e in report.edges.iter().filter(|e| !e.pair.loop_closure) {
        registered.insert(e.pair.from);
        registered.insert(e.pair.to);
    }
    let reason_of: HashMap<usize, &str> = report
        .failed
        .iter()
        .map(|f| (f.pair.from, f.reason.as_str()))
        .collect();
    let mut tried: Vec<usize> = pairs
        .iter()
        .filter(|p| !p.loop_closure)
        .flat_map(|p| [p.from, p.to])
        .collect();
    tried.sort_by(|&a, &b| {
        let (fa, fb) = (&survey.frames[a], &survey.frames[b]);
        (fa.camera, fa.time_s)
            .partial_cmp(&(fb.camera, fb.time_s))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    tried.dedup();
    let mut out = Vec::new();
    let mut run: Vec<usize> = Vec::new();
    let mut flush = |run: &mut Vec<usize>| {
        if run.len() >= 3 {
            let (first, last) = (run[0], run[run.len() - 1]);
            let why = run
                .iter()
                .find_map(|i| reason_of.get(i))
                .copied()
                .unwrap_or("no confident registration");
            out.push(crate::error::Warning {
                location: format!(
                    "frames `{}` to `{}`",
                    survey.frames[first].frame_id, survey.frames[last].frame_id
                ),
                message: format!(
                    "{} frames registered to none of their neighbours ({why}): odometry alone places them",
                    run.len()
                ),
            });
        }
        run.clear();
    };
    let mut camera = None;
    for &i in &tried {
        if camera != Some(survey.frames[i].camera) {
            flush(&mut run);
            camera = Some(survey.frames[i].camera);
        }
        if registered.contains(&i) {
            flush(&mut run);
        } else {
            run.push(i);
        }
    }
    flush(&mut run);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RegisterParams;

    /// A survey of one camera driving 10 m east and back west over the same ceiling.
    fn out_and_back() -> (Survey, crate::anchors::ReferencePoses) {
        let camera = crate::simulate::render_drift_frames(1, 1, 0.5).0;
        let mut frames = Vec::new();
        let mut poses = Vec::new();
        for k in 0..40 {
            let (x, theta) = if k < 20 {
                (k as f64 * 0.5, 0.0)
            } else {
                ((39 - k) as f64 * 0.5 + 0.1, std::f64::consts::PI)
            };
            let pose = Pose2::new(x, 0.05 * (k % 3) as f64, theta);
            frames.push(crate::survey::Frame::odometry_only(
                format!("r{k}"),
                k as f64,
                pose,
            ));
            poses.push(Some(pose));
        }
        let survey = Survey {
            root: std::path::PathBuf::new(),
            data: crate::survey::SurveyData {
                manifest: crate::survey::Manifest {
                    name: "out and back".into(),
                    cameras: vec![camera],
                },
                frames,
                ..Default::default()
            },
            skipped: Vec::new(),
            decoded: Default::default(),
            warnings: Vec::new(),
        };
        let guess = crate::anchors::solve_reference_poses(&survey.frames, &[], &Default::default());
        assert_eq!(guess.world_from_vehicle, poses);
        (survey, guess)
    }

    #[test]
    fn pairs_are_the_next_frames_and_the_other_pass() {
        let (survey, guess) = out_and_back();
        let pairs = candidate_pairs(
            &survey,
            &guess.world_from_vehicle,
            &RegisterParams::default(),
        );
        let next: Vec<&Pair> = pairs.iter().filter(|p| !p.loop_closure).collect();
        let loops: Vec<&Pair> = pairs.iter().filter(|p| p.loop_closure).collect();
        // Each frame with its next two (the turn at the far end breaks none: the
        // footprints still overlap).
        assert_eq!(next.len(), 39 + 38, "{next:?}");
        assert!(
            next.iter()
                .all(|p| p.to == p.from + 1 || p.to == p.from + 2)
        );
        // Every frame of the first pass meets the second pass over the same ceiling,
        // at most twice, and never a frame of its own stretch of the run.
        assert!(loops.len() >= 30, "{}", loops.len());
        assert!(
            loops
                .iter()
                .all(|p| p.from < 20 && p.to >= 20 && p.to.abs_diff(p.from) > 3)
        );
        for a in 0..20 {
            assert!(loops.iter().filter(|p| p.from == a).count() <= 2);
        }
        // Turned off with neighbours = 0.
        let off = RegisterParams {
            neighbours: 0,
            ..Default::default()
        };
        assert!(candidate_pairs(&survey, &guess.world_from_vehicle, &off).is_empty());
    }
}
