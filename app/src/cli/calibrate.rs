//! `timtam calibrate`: a map calibrates its refinement gate on its own ceiling.

use super::{load_survey, progress_bar, write_json};
use anyhow::{Context, Result};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::gate::GateCalibration;
use timtam_core::params::Params;
use timtam_core::pipeline::calibrate::{CalibrateOptions, calibrate_map};

pub fn calibrate(
    map_dir: &Path,
    survey_path: &Path,
    params: Option<&Path>,
    json: Option<&Path>,
) -> Result<()> {
    let map = timtam_core::map::Map::load(map_dir)
        .with_context(|| format!("loading map {}", map_dir.display()))?;
    let params = match params {
        Some(p) => Params::load(p)?,
        None => map.manifest.params.clone(),
    };
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("refining held-out frames");
    let gate = calibrate_map(
        map_dir,
        &survey,
        &params,
        &CalibrateOptions::default(),
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
        &AtomicBool::new(false),
    )
    .with_context(|| format!("calibrating the gate of {}", map_dir.display()))?;
    bar.finish_and_clear();
    eprintln!("{}", describe(&gate));
    if let Some(json) = json {
        write_json(
            json,
            &serde_json::json!({"format": "timtam-calibrate/1", "map": map_dir.display().to_string(), "gate": gate}),
        )?;
        let stem = json
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "calibrate".into());
        let dir = json.parent().unwrap_or(Path::new("."));
        let plot = dir.join(format!("{stem}_reliability.png"));
        timtam_core::plots::reliability(&plot, "RELIABILITY OF THE MAP'S GATE", &gate.reliability)?;
        eprintln!("wrote {} and {}", json.display(), plot.display());
    }
    Ok(())
}

/// The calibration in a few lines for people.
fn describe(gate: &GateCalibration) -> String {
    let [held_out, scores] = gate.summary();
    format!("gate: {}\n  {held_out}\n  {scores}", gate.source_text())
}
