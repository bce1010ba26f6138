//! `timtam info MAPDIR`: what a map is and what it was built from, and whether the
//! surveys on disk still match it.

use anyhow::{Context, Result};
use std::path::Path;
use timtam_core::map::Map;
use timtam_core::provenance::{SurveyState, check};

pub fn info(dir: &Path) -> Result<()> {
    let map = Map::load(dir).with_context(|| format!("reading the map {}", dir.display()))?;
    let m = &map.manifest;
    println!("{}: {}", dir.display(), m.format);
    println!(
        "  {} frames used, {} skipped, resolution {} m",
        m.frames_used,
        m.frames_skipped.len(),
        m.params.mosaic.resolution_m
    );
    for level in &m.levels {
        println!(
            "  level {}: {} x {} px from x {} y {}, {} frames",
            level.level.as_deref().unwrap_or("(single)"),
            level.width,
            level.height,
            level.x_min,
            level.y_max,
            level.frames
        );
    }
    match &m.grid {
        Some(g) => println!(
            "  mine grid: {g}{}",
            match g.control.iter().filter(|c| c.suspect).count() {
                0 => String::new(),
                n => format!(", {n} suspect"),
            }
        ),
        None => println!("  mine grid: none (the survey has no control.csv)"),
    }
    match &m.gate {
        Some(g) => {
            let [held_out, scores] = g.summary();
            println!(
                "  gate: {}, for `{}` at {} m a pixel\n    {held_out}\n    {scores}",
                g.source_text(),
                g.score,
                g.resolution_m
            );
        }
        None => {
            println!("  gate: the shipped model (not calibrated on this map: `timtam calibrate`)")
        }
    }
    let Some(p) = &m.provenance else {
        println!("  provenance: not recorded (a map written before timtam recorded it)");
        return Ok(());
    };
    println!("  built by timtam {}", p.timtam_version);
    println!(
        "  curation used: {} anchors, {} exclusions, {} masks (sha256 {})",
        p.used.anchors,
        p.used.exclusions,
        p.used.masks,
        &p.used.sha256[..p.used.sha256.len().min(16)]
    );
    let base = dir.parent().unwrap_or(Path::new("."));
    let states = check(p, base);
    for (source, (path, state)) in p.surveys.iter().zip(&states) {
        println!("  survey {path}");
        for (name, hash) in &source.files {
            let shown = hash
                .as_deref()
                .map_or("absent".to_string(), |h| h[..16.min(h.len())].to_string());
            println!("    {name:15} {shown}");
        }
        match state {
            SurveyState::Unchanged => println!("    on disk: unchanged since the build"),
            SurveyState::Changed(files) => {
                println!("    on disk: CHANGED since the build: {}", files.join(", "))
            }
            SurveyState::Missing => println!("    on disk: not found"),
        }
    }
    Ok(())
}
