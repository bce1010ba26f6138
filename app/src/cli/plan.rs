//! `timtam plan-check` and `timtam export-dxf`: a map against the mine's plan, and the
//! map for the planning software, in the mine grid `control.csv` fixes.

use super::write_json;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use timtam_core::map::Map;
use timtam_core::plan::{GridFit, Plan};

/// The plan a map is checked against: `--plan`, else the first survey's `plan.dxf`.
fn plan_path(map: &Map, given: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let in_survey = map
        .survey_paths()
        .first()
        .map(|s| s.join("plan.dxf"))
        .filter(|p| p.is_file());
    in_survey.with_context(|| {
        format!(
            "no plan: the survey of {} has no plan.dxf; name one with --plan FILE.dxf",
            map.dir.display()
        )
    })
}

pub fn print_grid(grid: &GridFit) {
    eprintln!("grid: {grid}");
    for c in &grid.control {
        let left_out = c
            .left_out_residual_m
            .map(|r| format!(", {:.1} mm off the others' fit", 1000.0 * r))
            .unwrap_or_default();
        eprintln!(
            "  {}: {:.1} mm{left_out}{}",
            c.point_id,
            1000.0 * c.residual_m,
            if c.suspect { "  SUSPECT" } else { "" }
        );
    }
}

pub fn plan_check(
    map_dir: &Path,
    json: &Path,
    plan: Option<&Path>,
    results: Option<&Path>,
    half_width_m: Option<f64>,
) -> Result<()> {
    let map = Map::load(map_dir)?;
    let plan_file = plan_path(&map, plan)?;
    let plan = Plan::load(&plan_file)?;
    let results = results.map(super::export::read_results).transpose()?;
    let check = timtam_core::pipeline::plan::check_map_against_plan(
        &map,
        &plan,
        results.as_deref(),
        half_width_m,
    )
    .with_context(|| {
        format!(
            "checking {} against {}",
            map_dir.display(),
            plan_file.display()
        )
    })?;
    let stem = json
        .file_stem()
        .map_or("plan-check".into(), |s| s.to_string_lossy().into_owned());
    let plot = json.with_file_name(format!("{stem}_offset.png"));
    let mut doc = serde_json::to_value(&check)?;
    doc["map"] = serde_json::json!(map_dir.display().to_string());
    doc["plan_file"] = serde_json::json!(plan_file.display().to_string());
    doc["plot"] = serde_json::json!(plot.file_name().map(|n| n.to_string_lossy().into_owned()));
    write_json(json, &doc)?;
    timtam_core::plan::check::plot_offsets(&plot, &check)?;
    for w in check.plan.warnings.iter().chain(&check.warnings) {
        eprintln!("warning: {w}");
    }
    let (read, skipped) = (check.plan.read_text(), check.plan.skipped_text());
    eprintln!(
        "plan {}: {} lines from {}{}",
        plan_file.display(),
        plan.lines.len(),
        if read.is_empty() { "nothing" } else { &read },
        if skipped.is_empty() {
            String::new()
        } else {
            format!("; not read: {skipped}")
        }
    );
    match &check.grid {
        Some(g) => print_grid(g),
        None => eprintln!(
            "grid: none recorded in map.json (the survey has no control.csv): the plan is taken in the survey's frame"
        ),
    }
    let t = &check.trajectory;
    println!(
        "reference poses against the centreline: {} frames, RMSE {:.3} m, mean offset {:+.3} m, max {:.3} m",
        t.frames, t.rmse_m, t.mean_offset_m, t.max_abs_offset_m
    );
    for l in &check.levels {
        println!(
            "  {}: {} frames, RMSE {:.3} m, mean {:+.3} m, max {:.3} m (half-width {:.2} m){}",
            l.level.as_deref().unwrap_or("(one level)"),
            l.stats.frames,
            l.stats.rmse_m,
            l.stats.mean_offset_m,
            l.stats.max_abs_offset_m,
            l.half_width_m,
            if l.without_centreline > 0 {
                format!(", {} with no centreline on the level", l.without_centreline)
            } else {
                String::new()
            }
        );
    }
    if let Some(q) = &check.queries {
        println!(
            "applied queries: {} frames, RMSE {:.3} m, max {:.3} m",
            q.frames, q.rmse_m, q.max_abs_offset_m
        );
    }
    println!("{} stretches off the plan", check.off_plan.len());
    for s in check.off_plan.iter().take(10) {
        println!(
            "  {} {} .. {}: {} frames, up to {:.2} m off",
            s.level.as_deref().unwrap_or(""),
            s.from_frame,
            s.to_frame,
            s.frames,
            s.max_abs_offset_m
        );
    }
    eprintln!("wrote {} and {}", json.display(), plot.display());
    Ok(())
}

/// The grid `map.json` records, where `--grid` asks for it.
pub fn map_grid(map: &Map, grid: bool) -> Result<Option<timtam_core::plan::GridTransform>> {
    if !grid {
        return Ok(None);
    }
    match &map.manifest.grid {
        Some(g) => Ok(Some(g.transform)),
        None => bail!(
            "--grid: {} records no grid (its survey has no control.csv; add one and build again)",
            map.dir.join("map.json").display()
        ),
    }
}

pub fn export_dxf(map_dir: &Path, out: &Path, grid: bool) -> Result<()> {
    let map = Map::load(map_dir)?;
    let transform = map_grid(&map, grid)?;
    let content = timtam_core::export::dxf::content_of_map(&map)
        .with_context(|| format!("reading {}", map_dir.display()))?;
    timtam_core::export::dxf::check_content(out, &content)?;
    let s = timtam_core::export::dxf::write_dxf(out, &content, transform.as_ref())?;
    eprintln!(
        "wrote {} ({}): {} trajectories ({} vertices), {} anchors, {} markers, {} changes, {} outlines",
        out.display(),
        if transform.is_some() {
            "mine grid"
        } else {
            "survey frame"
        },
        s.trajectories,
        s.trajectory_vertices,
        s.anchors,
        s.markers,
        s.changes,
        s.outlines
    );
    Ok(())
}
