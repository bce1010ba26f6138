//! `timtam build`: a survey's ceiling mosaics into a map folder.

use super::{load_params, load_survey, progress_bar, with_level_limit};
use anyhow::{Context, Result};
use std::sync::atomic::AtomicBool;
use timtam_core::pipeline;

pub fn build(
    survey_path: &std::path::Path,
    out: &std::path::Path,
    params: Option<&std::path::Path>,
    max_level_pixels: Option<u64>,
) -> Result<()> {
    let params = with_level_limit(load_params(params)?, max_level_pixels)?;
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("building mosaic");
    let cancel = AtomicBool::new(false);
    let report = pipeline::build_map(
        &survey,
        &params,
        out,
        &mut |p| {
            bar.set_message(p.stage.label());
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
        &cancel,
    )
    .with_context(|| format!("building {}", out.display()))?;
    bar.finish_and_clear();
    for w in &report.poses.warnings {
        eprintln!("warning: {w}");
    }
    // Those skipped at load were said with the survey's warnings.
    for s in report
        .skipped
        .iter()
        .filter(|s| !survey.is_skipped(&s.frame_id))
    {
        eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
    }
    let poses = &report.poses;
    if let Some(r) = &poses.registration {
        let disagreeing: Vec<&timtam_core::anchors::EdgeResidual> =
            poses.edges.iter().filter(|e| e.disagrees()).collect();
        eprintln!(
            "poses: {} of {} frame pairs registered ({} loop closures, {:.1} ms a pair), {} edges, {} disagree with the rest",
            r.edges,
            r.pairs,
            r.loop_closures,
            r.ms_per_pair,
            poses.edges.len(),
            disagreeing.len()
        );
        for e in disagreeing.iter().take(10) {
            eprintln!(
                "  disagrees: {} {} -> {}: {:.1} mm, {:.2} deg off ({:.1} sigma, weight {:.2})",
                e.kind.name(),
                e.from,
                e.to,
                e.residual_mm,
                e.residual_deg,
                e.normalised,
                e.weight
            );
        }
        if disagreeing.len() > 10 {
            eprintln!(
                "  ... and {} more in pose_graph.csv",
                disagreeing.len() - 10
            );
        }
    }
    if let Some(m) = &poses.markers {
        let count = |f: fn(&timtam_core::markers::MarkerStatus) -> bool| {
            m.markers.iter().filter(|r| f(&r.status)).count()
        };
        use timtam_core::markers::MarkerStatus as S;
        eprintln!(
            "markers: {} of {} surveyed used ({} anchors from {} sightings), {} not seen, {} inconsistent, {} rejected; {} of {} frames searched in {:.2} s",
            count(|s| *s == S::Used),
            m.markers.len(),
            m.anchors_used(),
            m.sightings.len(),
            count(|s| *s == S::NotSeen),
            count(|s| matches!(s, S::Inconsistent { .. })),
            count(|s| *s == S::Rejected),
            m.frames_searched,
            m.frames_considered,
            m.detect_s
        );
    }
    if let Some(e) = pipeline::reference_pose_error(&survey, poses) {
        eprintln!("reference poses against ground truth: {}", e.describe());
    }
    let m = &report.manifest;
    for level in &m.levels {
        eprintln!(
            "level {}: {} frames, {}x{} px at {} m/px",
            level.level.as_deref().unwrap_or("(single)"),
            level.frames,
            level.width,
            level.height,
            level.resolution_m
        );
    }
    eprintln!(
        "wrote {}/map.json: {} frames used, {} skipped, {:.2} s",
        out.display(),
        m.frames_used,
        m.frames_skipped.len(),
        report.build_s
    );
    Ok(())
}
