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
    rigid_grid: bool,
) -> Result<()> {
    let params = with_grid(
        with_level_limit(load_params(params)?, max_level_pixels)?,
        rigid_grid,
    );
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("building mosaic");
    let cancel = AtomicBool::new(false);
    let report = pipeline::build_map(
        &survey,
        &params,
        out,
        &mut |p| show_progress(&bar, p),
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
        let remembered = if r.remembered > 0 {
            format!(", {} remembered from the last build", r.remembered)
        } else {
            String::new()
        };
        eprintln!(
            "poses: {} of {} frame pairs registered ({} loop closures, {:.1} ms a pair{remembered}), {} edges, {} disagree with the rest",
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
    if let Some(k) = &poses.odometry_calibration {
        let drift = if k.heading_drift_estimated {
            format!(
                "heading drift {:+.4}°/m",
                k.heading_drift_rad_per_m.to_degrees()
            )
        } else {
            "heading drift held (no anchors 100 m apart)".to_string()
        };
        eprintln!(
            "odometry as the solve calibrated it: distances {:+.2} %, {drift}",
            100.0 * k.scale_error
        );
    }
    if let Some(e) = pipeline::reference_pose_error(&survey, poses) {
        eprintln!("reference poses against ground truth: {}", e.describe());
    }
    let m = &report.manifest;
    print_levels(m);
    eprintln!(
        "wrote {}/map.json: {} frames used, {} skipped, {:.2} s",
        out.display(),
        m.frames_used,
        m.frames_skipped.len(),
        report.build_s
    );
    Ok(())
}

/// `timtam build S1 S2 ...`: a map of several runs.
pub fn build_runs(
    survey_paths: &[std::path::PathBuf],
    initial_poses: &[String],
    out: &std::path::Path,
    params: Option<&std::path::Path>,
    max_level_pixels: Option<u64>,
    rigid_grid: bool,
) -> Result<()> {
    use timtam_core::runs;
    let params = with_grid(
        with_level_limit(load_params(params)?, max_level_pixels)?,
        rigid_grid,
    );
    let surveys: Vec<timtam_core::Survey> = survey_paths
        .iter()
        .map(|p| load_survey(p))
        .collect::<Result<_>>()?;
    let mut inputs: Vec<runs::RunInput> = surveys.iter().map(runs::RunInput::of).collect();
    for text in initial_poses {
        let (run, pose) =
            parse_initial_pose(text, &surveys).with_context(|| format!("--initial-pose {text}"))?;
        inputs[run].initial_pose = Some(pose);
    }
    let bar = progress_bar("building mosaic");
    let cancel = AtomicBool::new(false);
    let report = runs::build_runs_map(
        &inputs,
        &params,
        out,
        &mut |p| show_progress(&bar, p),
        &cancel,
    )
    .with_context(|| format!("building {}", out.display()))?;
    bar.finish_and_clear();
    for (k, (run, survey)) in report.runs.iter().zip(&surveys).enumerate() {
        let label = format!("run {} ({})", k + 1, run.survey);
        if !run.placed {
            eprintln!("warning: {label}: {}", run.message);
            continue;
        }
        if let Some(poses) = &run.poses {
            for w in &poses.warnings {
                eprintln!("warning: {label}: {w}");
            }
        }
        let a = run.anchors;
        let mut line = format!(
            "{label}: {} frames, anchors {} manual, {} marker, {} automatic; {:.1} m² new, {:.1} m² over the map before it",
            run.frames_used, a.manual, a.marker, a.automatic, run.new_area_m2, run.overlap_m2
        );
        if let Some(r) = &run.registration {
            line.push_str(&format!(
                "; registered: {} of {} frames confident, {} inconsistent left out, {:.1} frames/s",
                r.confident, r.tried, r.inconsistent, r.frames_per_s
            ));
        }
        eprintln!("{line}");
        if let Some(e) = run
            .poses
            .as_ref()
            .and_then(|p| pipeline::reference_pose_error(survey, p))
        {
            eprintln!("  reference poses against ground truth: {}", e.describe());
        }
    }
    for c in &report.changes {
        eprintln!(
            "change: level {}, run {}: {:.2} m² in x {:.2}..{:.2}, y {:.2}..{:.2} ({:.0} % of pixels conflict)",
            c.level.as_deref().unwrap_or("(single)"),
            c.run + 1,
            c.area_m2,
            c.x_min,
            c.x_max,
            c.y_min,
            c.y_max,
            100.0 * c.conflict
        );
    }
    for s in &report.skipped {
        if !surveys.iter().any(|v| v.is_skipped(&s.frame_id)) {
            eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
        }
    }
    let m = &report.manifest;
    print_levels(m);
    eprintln!(
        "wrote {}/map.json: {} runs ({} placed), {} frames used, {} changes, {:.2} s",
        out.display(),
        report.runs.len(),
        report.runs.iter().filter(|r| r.placed).count(),
        m.frames_used,
        report.changes.len(),
        report.build_s
    );
    Ok(())
}

/// `RUN:FRAME:X,Y,THETA` → the run's index and its initial pose.
fn parse_initial_pose(
    text: &str,
    surveys: &[timtam_core::Survey],
) -> Result<(usize, timtam_core::runs::InitialPose)> {
    let mut parts = text.splitn(3, ':');
    let (Some(run), Some(frame), Some(pose)) = (parts.next(), parts.next(), parts.next()) else {
        anyhow::bail!("expected RUN:FRAME:X,Y,THETA");
    };
    let run: usize = run
        .trim()
        .parse()
        .ok()
        .filter(|r| (1..=surveys.len()).contains(r))
        .with_context(|| format!("RUN must be 1 to {}, got `{run}`", surveys.len()))?;
    let survey = &surveys[run - 1];
    if !survey.frames.iter().any(|f| f.frame_id == frame) {
        anyhow::bail!(
            "run {run} ({}) has no frame `{frame}`",
            survey.root.display()
        );
    }
    let numbers: Vec<f64> = pose
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("X,Y,THETA must be three numbers, got `{pose}`"))?;
    let [x, y, theta] = numbers.as_slice() else {
        anyhow::bail!("X,Y,THETA must be three numbers, got `{pose}`");
    };
    if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
        anyhow::bail!("X,Y,THETA must be finite, got `{pose}`");
    }
    Ok((
        run - 1,
        timtam_core::runs::InitialPose {
            frame_id: frame.to_string(),
            world_from_vehicle: timtam_core::Pose2::new(*x, *y, *theta),
        },
    ))
}

/// A build's progress on the bar: its stage, and how far it is.
fn show_progress(bar: &indicatif::ProgressBar, p: &timtam_core::mosaic::BuildProgress) {
    bar.set_message(p.stage.label());
    bar.set_length(p.total as u64);
    bar.set_position(p.done as u64);
}

/// One line per level of the map written.
/// The parameters with `--rigid-grid` in place of `grid.model`.
fn with_grid(mut params: timtam_core::params::Params, rigid: bool) -> timtam_core::params::Params {
    if rigid {
        params.grid.model = timtam_core::params::GridModel::Rigid;
    }
    params
}

fn print_levels(m: &timtam_core::map::MapManifest) {
    if let Some(g) = &m.grid {
        super::plan::print_grid(g);
    }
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
}
