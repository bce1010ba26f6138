//! The markers' part of the pose solve (`pipeline::solve_poses`): finding the surveyed
//! tags in the reference frames, the anchors of the consistent ones, and what the build
//! reports of each marker.

use crate::geometry::Pose2;
use crate::survey::Survey;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// The sightings of a survey's markers and the pose each implies.
pub(crate) struct FoundMarkers {
    pub(crate) poses: std::collections::BTreeMap<u32, Vec<crate::markers::SightingPose>>,
    scales: std::collections::BTreeMap<u32, f64>,
    problems: Vec<crate::markers::SightingProblem>,
    considered: usize,
    searched: usize,
    detect_s: f64,
}

pub(crate) fn find_markers(
    survey: &Survey,
    progress: &(dyn Fn(crate::mosaic::BuildStage, usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Option<FoundMarkers> {
    if survey.markers.is_empty() {
        return None;
    }
    let start = Instant::now();
    let search = crate::markers::detect_in_survey(
        survey,
        &|done, total| progress(crate::mosaic::BuildStage::Markers, done, total),
        cancel,
    );
    let detect_s = start.elapsed().as_secs_f64();
    let (poses, scales, problems) = crate::markers::sighting_poses(survey, &search.sightings);
    Some(FoundMarkers {
        poses,
        scales,
        problems,
        considered: search.frames_considered,
        searched: search.frames_searched,
        detect_s,
    })
}

/// The anchors of the final solve (the manual ones and those of the consistent,
/// unrejected markers) and what became of every marker.
pub(crate) fn marker_anchors(
    survey: &Survey,
    manual: &[crate::survey::Anchor],
    rejected: &std::collections::BTreeSet<u32>,
    found: FoundMarkers,
    solve: &(dyn Fn(&[crate::survey::Anchor]) -> Vec<Option<Pose2>> + Sync),
    cancel: &AtomicBool,
) -> (Vec<crate::survey::Anchor>, crate::markers::MarkerSummary) {
    use crate::markers::MarkerStatus;
    let candidates: std::collections::BTreeSet<u32> = found
        .poses
        .keys()
        .copied()
        .filter(|id| !rejected.contains(id))
        .collect();
    let inconsistent =
        crate::markers::check_consistency(survey, &found.poses, &candidates, manual, solve, cancel);
    let used: std::collections::BTreeSet<u32> = candidates
        .iter()
        .copied()
        .filter(|id| !inconsistent.contains_key(id))
        .collect();
    let mut anchors = manual.to_vec();
    anchors.extend(crate::markers::anchors_of(&found.poses, &used, manual));
    let reports = survey
        .markers
        .iter()
        .map(|m| {
            let sightings = found.poses.get(&m.marker_id);
            let status = if rejected.contains(&m.marker_id) {
                MarkerStatus::Rejected
            } else if let Some(&(offset_m, heading_deg)) = inconsistent.get(&m.marker_id) {
                MarkerStatus::Inconsistent {
                    offset_m,
                    heading_deg,
                }
            } else if sightings.is_none_or(|s| s.is_empty()) {
                MarkerStatus::NotSeen
            } else {
                MarkerStatus::Used
            };
            let (residual_mm, residual_deg) = match status {
                MarkerStatus::Inconsistent {
                    offset_m,
                    heading_deg,
                } => (Some(offset_m * 1e3), Some(heading_deg)),
                _ => (None, None),
            };
            crate::markers::MarkerReport {
                marker_id: m.marker_id,
                level: m.level.clone(),
                frames: sightings
                    .map(|s| s.iter().map(|s| s.frame_id.clone()).collect())
                    .unwrap_or_default(),
                status,
                height_offset_m: found.scales.get(&m.marker_id).map(|&scale| {
                    let h = sightings
                        .and_then(|s| s.first())
                        .map(|s| survey.camera(&survey.frames[s.frame]).ceiling_distance_m)
                        .unwrap_or(0.0);
                    h / scale - h
                }),
                residual_mm,
                residual_deg,
            }
        })
        .collect();
    let summary = crate::markers::MarkerSummary {
        markers: reports,
        problems: found.problems,
        frames_considered: found.considered,
        frames_searched: found.searched,
        detect_s: found.detect_s,
        sightings: found.poses.into_values().flatten().collect(),
    };
    (anchors, summary)
}

/// The markers' news for the build's warnings: ids seen but not surveyed, poor
/// sightings, markers left out.
pub(crate) fn marker_warnings(
    summary: &crate::markers::MarkerSummary,
) -> Vec<crate::error::Warning> {
    use crate::markers::MarkerStatus;
    // One line per marker and reason, naming the frames.
    let mut grouped: std::collections::BTreeMap<(u32, String), Vec<&str>> = Default::default();
    for p in &summary.problems {
        let reason = if p.reason.starts_with("corners") {
            format!(
                "corners fit the surveyed square worse than {:.0} mm RMS",
                crate::markers::MAX_FIT_RMS_M * 1e3
            )
        } else {
            p.reason.clone()
        };
        grouped
            .entry((p.marker_id, reason))
            .or_default()
            .push(&p.frame_id);
    }
    let mut out: Vec<crate::error::Warning> = grouped
        .into_iter()
        .map(|((id, reason), frames)| crate::error::Warning {
            location: format!("marker {id}"),
            message: format!(
                "{reason} in {} frame{} ({}){}",
                frames.len(),
                if frames.len() == 1 { "" } else { "s" },
                frames.join(", "),
                if reason.starts_with("corners") {
                    ": left out"
                } else {
                    ""
                }
            ),
        })
        .collect();
    for m in &summary.markers {
        if let MarkerStatus::Inconsistent {
            offset_m,
            heading_deg,
        } = m.status
        {
            out.push(crate::error::Warning {
                location: format!("marker {}", m.marker_id),
                message: format!(
                    "its {} sightings are {:.0} mm and {heading_deg:.1}° from where the odometry, the images and the other anchors put those frames: moved, knocked off or surveyed wrong; left out",
                    m.frames.len(),
                    offset_m * 1e3
                ),
            });
        }
    }
    out
}
