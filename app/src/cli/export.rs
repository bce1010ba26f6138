//! `timtam export-rrd`, `export-geojson`, `export-g2o` and `import-g2o`: Rerun
//! recordings, GeoJSON and g2o pose graphs for other tools.

use super::{load_params, load_survey, progress_bar};
use anyhow::{Context, Result};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::anchors::{AdjustmentNoise, solve_reference_poses};
use timtam_core::export;

pub fn rrd(
    survey_path: &Path,
    out: &Path,
    params: Option<&Path>,
    noise: &timtam_core::evaluate::CoarseNoise,
) -> Result<()> {
    let params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("building, refining and recording");
    bar.set_length(1);
    let summary = export::rerun::export_survey(
        &survey,
        &params,
        noise,
        export::rerun::Sink::File(out),
        &AtomicBool::new(false),
    )
    .with_context(|| format!("exporting {} to {}", survey_path.display(), out.display()))?;
    bar.finish_and_clear();
    for l in &summary.left_out {
        eprintln!("warning: left out of the recording: {l}");
    }
    eprintln!(
        "wrote {}: {} levels, {} reference frames, {} queries, {} scans",
        out.display(),
        summary.levels,
        summary.reference_frames,
        summary.queries,
        summary.scans
    );
    Ok(())
}

/// `timtam export-geotiff`.
pub fn geotiff(map_dir: &Path, out: Option<&Path>, grid: bool) -> Result<()> {
    let map = timtam_core::map::Map::load(map_dir)?;
    let transform = super::plan::map_grid(&map, grid)?;
    let out = out.unwrap_or(map_dir);
    let bar = progress_bar("writing GeoTIFF layers");
    let written = export::geotiff::write_map(&map, out, transform.as_ref(), &|done, total| {
        bar.set_length(total);
        bar.set_position(done);
    })?;
    bar.finish_and_clear();
    for path in &written {
        println!("wrote {}", path.display());
    }
    println!(
        "{} GeoTIFF layers in the CRS \"{}\", nodata 0, validity as the mask{}",
        written.len(),
        if transform.is_some() {
            export::geotiff::GRID_CRS_NAME
        } else {
            export::geotiff::CRS_NAME
        },
        if transform.is_some() {
            ", a .tfw world file beside each"
        } else {
            ""
        }
    );
    Ok(())
}

/// The `results` of a `timtam refine` or `timtam eval` JSON.
pub fn read_results(path: &Path) -> Result<Vec<timtam_core::pipeline::QueryResult>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    serde_json::from_value(doc["results"].clone())
        .with_context(|| format!("{}: no `results` of timtam refine or eval", path.display()))
}

pub fn geojson(
    survey_path: &Path,
    out: &Path,
    results: Option<&Path>,
    grid: Option<timtam_core::params::GridModel>,
) -> Result<()> {
    let survey = load_survey(survey_path)?;
    let results = results.map(read_results).transpose()?.unwrap_or_default();
    let grid = match grid {
        Some(model) => Some(
            timtam_core::plan::grid::survey_grid(&survey, model)?.with_context(|| {
                format!(
                    "--grid: {} has no control.csv to fit the mine grid with",
                    survey_path.display()
                )
            })?,
        ),
        None => None,
    };
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let layers = export::geojson_layers(
        &survey,
        &survey.all_anchors(),
        &results,
        &timtam_core::survey::gallery_levels(&survey, &poses.world_from_vehicle),
    );
    let mut layers = layers;
    if let Some(g) = &grid {
        super::plan::print_grid(g);
        export::layers_in_grid(&mut layers, &g.transform);
    }
    export::write_geojson(out, &layers)?;
    let counts: Vec<String> = layers
        .iter()
        .map(|l| {
            let n = l.document["features"].as_array().map_or(0, |f| f.len());
            format!("{}.geojson ({n} {})", l.name, l.geometry)
        })
        .collect();
    eprintln!("wrote {}: {}", out.display(), counts.join(", "));
    Ok(())
}

pub fn g2o(survey_path: &Path, out: &Path) -> Result<()> {
    let survey = load_survey(survey_path)?;
    let noise = AdjustmentNoise::default();
    let poses = solve_reference_poses(&survey.frames, &survey.all_anchors(), &noise);
    let written = export::write_g2o(out, &survey, &poses, &noise)?;
    eprintln!(
        "wrote {}: {} vertices (ids in trajectory_vertices.csv)",
        out.join("trajectory.g2o").display(),
        written.trajectory_vertices
    );
    if written.pose_graph {
        eprintln!(
            "wrote {} (node ids, heights and galleries in pose_graph_vertices.csv)",
            out.join("pose_graph.g2o").display()
        );
    }
    Ok(())
}

pub fn import_g2o(file: &Path, out: Option<&Path>) -> Result<()> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let g = timtam_core::survey::parse_g2o(file, &text)?;
    for w in &g.warnings {
        eprintln!("warning: {w}");
    }
    let three_d = g.vertices.iter().filter(|v| v.quaternion.is_some()).count();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for v in &g.vertices {
        for a in 0..3 {
            lo[a] = lo[a].min(v.position[a]);
            hi[a] = hi[a].max(v.position[a]);
        }
    }
    println!(
        "{}: {} vertices ({} SE2, {three_d} SE3), {} edges",
        file.display(),
        g.vertices.len(),
        g.vertices.len() - three_d,
        g.edges.len()
    );
    if !g.vertices.is_empty() {
        println!(
            "extent: x {:.2}..{:.2}, y {:.2}..{:.2}, z {:.2}..{:.2}",
            lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
        );
    }
    if let Some(dir) = out {
        let graph = g.to_pose_graph(&[]);
        timtam_core::io::create_dir_all(dir)?;
        graph.write_csv(dir)?;
        eprintln!("wrote {}/nodes.csv and edges.csv", dir.display());
    }
    Ok(())
}
