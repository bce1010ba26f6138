//! `timtam eval`: build the map, refine every query, and evaluate against ground truth,
//! with PNG plots beside the JSON.

use super::{CoarseArgs, load_params, load_survey, progress_bar, with_level_limit, write_json};
use anyhow::{Context, Result};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::evaluate::or_none_text;
use timtam_core::report;

pub fn eval(
    survey_path: &Path,
    json: &Path,
    params: Option<&Path>,
    max_level_pixels: Option<u64>,
    coarse: &CoarseArgs,
) -> Result<()> {
    let params = with_level_limit(load_params(params)?, max_level_pixels)?;
    let survey = load_survey(survey_path)?;
    let build_bar = progress_bar("building mosaic");
    let refine_bar = progress_bar("refining queries");
    let evaluation = report::evaluate_survey(
        &survey,
        survey_path.display().to_string(),
        &params,
        &coarse.spec(),
        &mut |p| {
            build_bar.set_message(p.stage.label());
            build_bar.set_length(p.total as u64);
            build_bar.set_position(p.done as u64);
        },
        &|done, total| {
            refine_bar.set_length(total as u64);
            refine_bar.set_position(done as u64);
        },
        &AtomicBool::new(false),
    )
    .with_context(|| format!("evaluating {}", survey_path.display()))?;
    build_bar.finish_and_clear();
    refine_bar.finish_and_clear();
    for w in &evaluation.warnings {
        eprintln!("warning: {w}");
    }
    let report = &evaluation.report;
    // Those skipped at load were said with the survey's warnings.
    for s in report
        .skipped_frames
        .iter()
        .filter(|s| !survey.is_skipped(&s.frame_id))
    {
        eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
    }
    write_json(json, &serde_json::to_value(report)?)?;
    if let Some(plots) =
        report::write_eval_plots(json, &survey, &evaluation.map, &params, &report.results)?
    {
        eprintln!(
            "plots: {}, {}, {}, {}{}",
            plots.error_cdf.display(),
            plots.confidence.display(),
            plots.reliability.display(),
            plots.worst.display(),
            plots
                .good_not_applied
                .as_ref()
                .map(|p| format!(", {}", p.display()))
                .unwrap_or_default()
        );
    }
    let s = &report.summary;
    if let Some(e) = &report.reference_pose_error_m {
        eprintln!("reference poses against ground truth: {}", e.describe());
    }
    eprintln!("{} queries: {}", s.queries, s.describe());
    if let Some(t) = &report.two_stage {
        let pct = |v: Option<f64>| or_none_text(v, |v| format!("{:.1}%", 100.0 * v));
        eprintln!(
            "two-stage (Wi-Fi coarse): {} of {} queries had a Wi-Fi coarse pose ({}), {} ended within {} m of the truth ({}), Wi-Fi coarse error median {}",
            t.wifi_available,
            t.queries,
            pct(t.availability),
            t.succeeded,
            t.success_m,
            pct(t.success_rate),
            or_none_text(t.wifi_coarse_error_m, |s| format!("{:.2} m", s.median)),
        );
    }
    Ok(())
}
