//! The reference poses of a survey, solved for a build, and what is reported of them:
//! anchors by source, the error against ground truth, the pose graph's residuals and
//! the poses as CSV.

use crate::anchors::{AdjustmentNoise, ReferencePoses, solve_reference_poses};
use crate::params::Params;
use crate::survey::{Role, Survey};
use std::sync::atomic::AtomicBool;

/// The reference poses of a survey (spec §4.2): the surveyed markers found in the
/// frames first (each sighting an anchor, spec §4.8), odometry and anchors, then, unless
/// `register.neighbours` is 0, every overlapping pair of reference frames registered
/// and all solved together. A marker whose sightings disagree with the map the others
/// give is left out; `rejected_markers` are a reviewer's. `progress(stage, done,
/// total)` counts frames searched for markers, then pairs registered. Stretches where
/// no pair registered (featureless ceiling) keep odometry and are reported. With
/// `register.relief`, the registrations' lengths are first corrected by the ceiling's
/// depth ([`crate::register::relief`]). With a `store`, each registration whose inputs
/// it remembers is taken from it (a rebuild after an anchor, exclusion, mask or review
/// changed), with the same poses as a fresh solve, bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn solve_poses(
    survey: &Survey,
    anchors: &[crate::survey::Anchor],
    reviews: &crate::anchors::EdgeReviews,
    rejected_markers: &std::collections::BTreeSet<u32>,
    params: &Params,
    progress: &(dyn Fn(crate::mosaic::BuildStage, usize, usize) + Sync),
    cancel: &AtomicBool,
    store: Option<&crate::register::RegistrationStore>,
) -> ReferencePoses {
    use crate::mosaic::BuildStage;
    let noise = AdjustmentNoise::default();
    let markers = crate::markers::solve::find_markers(survey, progress, cancel);
    let mut all_anchors = anchors.to_vec();
    if let Some(m) = &markers {
        let usable: std::collections::BTreeSet<u32> = m
            .poses
            .keys()
            .copied()
            .filter(|id| !rejected_markers.contains(id))
            .collect();
        all_anchors.extend(crate::markers::anchors_of(&m.poses, &usable, anchors));
    }
    let mut guess = solve_reference_poses(&survey.frames, &all_anchors, &noise);
    let pairs =
        crate::register::candidate_pairs(survey, &guess.world_from_vehicle, &params.register);
    if pairs.is_empty() && reviews.is_empty() && markers.is_none() {
        leave_out_excluded(survey, &mut guess);
        return guess;
    }
    let registering = |done, total| progress(BuildStage::Registering, done, total);
    let mut registration = crate::register::register_pairs(
        survey,
        &guess.world_from_vehicle,
        &pairs,
        params,
        store,
        &registering,
        cancel,
    );
    if params.register.relief {
        let depth =
            crate::register::relief::depth_profile(&registration.edges, survey.frames.len());
        let cameras = &survey.manifest.cameras;
        crate::register::relief::correct_lengths(&mut registration.edges, &depth, |i| {
            survey
                .frames
                .get(i)
                .and_then(|f| cameras.get(f.camera))
                .map_or(f64::NAN, |c| c.ceiling_distance_m)
        });
    }
    let solve_with = |anchors: &[crate::survey::Anchor],
                      edges: &[crate::register::Registration]| {
        crate::anchors::solve_reference_poses_reviewed(
            &survey.frames,
            anchors,
            &noise,
            edges,
            reviews,
        )
    };
    let solve = |anchors: &[crate::survey::Anchor]| solve_with(anchors, &registration.edges);
    let (anchors, summary) = match markers {
        Some(found) => {
            let (used, summary) = crate::markers::solve::marker_anchors(
                survey,
                anchors,
                rejected_markers,
                found,
                &|a| solve(a).world_from_vehicle,
                cancel,
            );
            (used, Some(summary))
        }
        None => (anchors.to_vec(), None),
    };
    let mut poses = solve(&anchors);
    if params.relief.estimate && !registration.edges.is_empty() {
        // The back's relief, with the registered pairs' relative poses seen on it in
        // place of the plane's registrations.
        // The plane's registrations with those on the back in their place, and each
        // one's place on the scale knots (those on the back have theirs).
        let merged = |on_back: &[crate::register::Registration],
                      at: &[Option<crate::anchors::ScaleAt>]| {
            let mut edges = registration.edges.clone();
            let mut scale_of = vec![None; edges.len()];
            for (e, place) in edges.iter_mut().zip(scale_of.iter_mut()) {
                if let Some(k) = on_back.iter().position(|b| b.pair == e.pair) {
                    *e = on_back[k];
                    *place = at.get(k).copied().flatten();
                }
            }
            (edges, scale_of)
        };
        let resolve = |on_back: &[crate::register::Registration],
                       at: &[Option<crate::anchors::ScaleAt>],
                       knots: &crate::anchors::ScaleKnots| {
            let (edges, scale_of) = merged(on_back, at);
            let (solved, factors) = crate::anchors::solve_reference_poses_scaled(
                &survey.frames,
                &anchors,
                &noise,
                &edges,
                reviews,
                &scale_of,
                knots,
            );
            (solved.world_from_vehicle, factors)
        };
        let estimate = crate::register::back::estimate(
            survey,
            &poses.world_from_vehicle,
            &registration.edges,
            params,
            &resolve,
            cancel,
        );
        if estimate.levels.iter().any(Option::is_some) {
            poses = solve_with(&anchors, &merged(&estimate.edges, &[]).0);
        }
        let heights: Vec<f64> = estimate
            .levels
            .iter()
            .flatten()
            .flat_map(|r| r.estimated_heights())
            .collect();
        let n = heights.len().max(1) as f64;
        // `+ 0.0`: no heights at all is 0, not the empty sum's -0.
        let mean = heights.iter().sum::<f64>() / n + 0.0;
        let deviation = (heights.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n).sqrt() + 0.0;
        poses.relief_summary = Some(crate::anchors::ReliefSummary {
            cells: estimate
                .levels
                .iter()
                .flatten()
                .map(|r| r.estimated())
                .sum(),
            cell_m: params.relief.cell_m,
            mean_mm: mean * 1e3,
            rms_mm: deviation * 1e3,
            pairs: estimate.edges.len(),
            windows: estimate.windows,
            seconds: estimate.seconds,
            plane_levels: estimate.plane_levels,
            rounds: estimate.rounds,
            deviation_mm: estimate.deviations_m.iter().map(|d| d * 1e3).collect(),
        });
        poses.relief = estimate.levels;
    }
    if let Some(mut summary) = summary {
        for report in summary.markers.iter_mut() {
            if report.status == crate::markers::MarkerStatus::Used {
                let mine: Vec<crate::markers::SightingPose> = summary
                    .sightings
                    .iter()
                    .filter(|s| s.marker_id == report.marker_id)
                    .cloned()
                    .collect();
                if let Some((d, h)) = crate::markers::residual_of(&mine, &poses.world_from_vehicle)
                {
                    report.residual_mm = Some(d * 1e3);
                    report.residual_deg = Some(h);
                }
            }
        }
        poses
            .warnings
            .extend(crate::markers::solve::marker_warnings(&summary));
        poses.markers = Some(summary);
    }
    if !pairs.is_empty() || !reviews.is_empty() {
        poses.registration = Some(crate::register::summarise(&pairs, &registration));
        poses
            .warnings
            .extend(crate::register::unregistered_stretches(
                survey,
                &pairs,
                &registration,
            ));
    }
    leave_out_excluded(survey, &mut poses);
    poses
}

/// Frames a curator excluded keep their place in the odometry chain (their odometry
/// and anchors are sound; their pictures are not) but get no pose: they are not in the
/// map nor in `reference_poses.csv`, and the survey lists them as skipped.
fn leave_out_excluded(survey: &Survey, poses: &mut ReferencePoses) {
    if survey.exclusions.is_empty() {
        return;
    }
    for (frame, pose) in survey
        .frames
        .iter()
        .zip(poses.world_from_vehicle.iter_mut())
    {
        if survey.is_excluded(&frame.frame_id) {
            *pose = None;
        }
    }
}

/// Anchors of the solve by source (spec 5: `{manual, marker, automatic}`).
pub fn anchor_counts(survey: &Survey, poses: &ReferencePoses) -> serde_json::Value {
    let marker = poses.markers.as_ref().map_or(0, |m| m.anchors_used());
    serde_json::json!(crate::map::AnchorCounts {
        manual: survey.all_anchors().len(),
        marker,
        automatic: 0,
    })
}

/// How far the solved reference poses are from the ground truth, where reference
/// frames have one.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PoseError {
    pub rms: f64,
    pub median: f64,
    pub max: f64,
    pub frames: usize,
}

impl PoseError {
    /// The error in one line for people.
    pub fn describe(&self) -> String {
        format!(
            "{:.1} mm RMS, {:.1} mm median, {:.1} mm max ({} frames)",
            self.rms * 1e3,
            self.median * 1e3,
            self.max * 1e3,
            self.frames
        )
    }
}

/// The reference poses' error against `gt_*`, or none without ground truth.
pub fn reference_pose_error(survey: &Survey, poses: &ReferencePoses) -> Option<PoseError> {
    let errors: Vec<f64> = survey
        .frames
        .iter()
        .zip(&poses.world_from_vehicle)
        .filter(|(f, _)| f.role == Role::Reference)
        .filter_map(|(f, p)| Some(p.as_ref()?.distance(f.gt.as_ref()?)))
        .collect();
    let stats = crate::evaluate::Stats::of(&errors)?;
    Some(PoseError {
        rms: (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt(),
        median: stats.median,
        max: errors.iter().copied().fold(0.0, f64::max),
        frames: stats.count,
    })
}

/// `pose_graph.csv`: every edge of the pose solve with its residual and robust weight.
pub fn pose_graph_csv(poses: &ReferencePoses) -> String {
    let mut text = String::from(
        "kind,from,to,residual_mm,residual_deg,normalised,weight,sigma_mm,sigma_deg,disagrees\n",
    );
    for e in &poses.edges {
        text.push_str(&format!(
            "{},{},{},{:.4},{:.5},{:.3},{:.4},{:.4},{:.5},{}\n",
            e.kind.name(),
            e.from,
            e.to,
            e.residual_mm,
            e.residual_deg,
            e.normalised,
            e.weight,
            e.sigma_mm,
            e.sigma_deg,
            e.disagrees()
        ));
    }
    text
}

/// `reference_poses.csv`: every placed reference frame's `world_from_vehicle`.
pub(super) fn poses_csv(survey: &Survey, poses: &ReferencePoses) -> String {
    let mut text = String::from("frame_id,x,y,theta\n");
    for (f, p) in survey.frames.iter().zip(&poses.world_from_vehicle) {
        if let Some(p) = p {
            text.push_str(&format!("{},{},{},{}\n", f.frame_id, p.x, p.y, p.theta));
        }
    }
    text
}
