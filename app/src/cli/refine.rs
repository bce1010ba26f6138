//! `timtam refine`: every query frame's coarse pose refined against a built map.

use super::{CoarseArgs, load_survey, progress_bar, write_json};
use anyhow::{Context, Result};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::params::Params;
use timtam_core::report::{self, RefineReport, RefineRun};
use timtam_core::survey::Survey;

/// Refines every query with the coarse stage of `coarse`, with a progress bar; prints
/// what the run skipped and the Wi-Fi scene's warnings.
pub(super) fn refine_with_progress(
    survey: &Survey,
    map: &timtam_core::refine::RefineMap,
    params: &Params,
    coarse: &CoarseArgs,
) -> Result<RefineRun> {
    let bar = progress_bar("refining queries");
    let run = report::refine_survey(
        survey,
        map,
        params,
        &coarse.spec(),
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
        &AtomicBool::new(false),
    )
    .with_context(|| format!("refining the queries of {}", survey.root.display()))?;
    bar.finish_and_clear();
    for w in &run.warnings {
        eprintln!("warning: {w}");
    }
    // Those skipped at load were said with the survey's warnings.
    for s in run
        .skipped
        .iter()
        .filter(|s| !survey.is_skipped(&s.frame_id))
    {
        eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
    }
    Ok(run)
}

pub fn refine(
    map_dir: &Path,
    survey_path: &Path,
    json: &Path,
    params: Option<&Path>,
    coarse: &CoarseArgs,
) -> Result<()> {
    let map = timtam_core::map::Map::load(map_dir)
        .with_context(|| format!("loading map {}", map_dir.display()))?;
    let mut params = match params {
        Some(p) => Params::load(p)?,
        None => map.manifest.params.clone(),
    };
    params.mosaic = map.manifest.params.mosaic.clone();
    let survey = load_survey(survey_path)?;
    let layers = timtam_core::refine::RefineMap::from_map(&map)?;
    let run = refine_with_progress(&survey, &layers, &params, coarse)?;
    let report = RefineReport::new(
        map_dir.display().to_string(),
        &survey,
        survey_path.display().to_string(),
        &params,
        coarse.mode(),
        run,
    );
    write_json(json, &serde_json::to_value(&report)?)?;
    eprintln!(
        "wrote {}: {} queries, {} refinements applied, {} skipped",
        json.display(),
        report.results.len(),
        report.results.iter().filter(|r| r.applied).count(),
        report.skipped_frames.len()
    );
    Ok(())
}
