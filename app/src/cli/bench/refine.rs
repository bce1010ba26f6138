//! `timtam bench refine`: a query's refinement timed over growing search windows, and
//! checked against the exhaustive search.

use anyhow::{Context, Result};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// `timtam bench refine`: per-query refinement time on one thread for a
/// `query_width_m` × `query_height_m` footprint, over growing search windows.
pub fn refine(survey_path: &std::path::Path, width_m: f64, height_m: f64) -> Result<()> {
    use timtam_core::refine::SearchOptions;
    let (survey, params, map) = refine_setup(survey_path, width_m, height_m)?;
    let queries: Vec<_> = survey
        .usable_frames(timtam_core::Role::Query)
        .filter_map(|(_, f)| Some((f, f.coarse?, f.gt?)))
        .collect();
    let images: Vec<_> = queries
        .iter()
        .map(|(f, _, _)| timtam_core::imageio::load_gray(&survey.image_path(f)))
        .collect::<std::result::Result<_, _>>()
        .map_err(anyhow::Error::msg)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    println!(
        "{} queries, footprint {:.0}x{:.0} px at {} m/px, {} headings, one thread",
        queries.len(),
        width_m / params.mosaic.resolution_m,
        height_m / params.mosaic.resolution_m,
        params.mosaic.resolution_m,
        2 * (params.refine.rot_rad / params.refine.rot_step_rad + 1e-9).floor() as usize + 1
    );
    println!(
        "{:>34} {:>10} {:>9} {:>9} {:>11} {:>8}",
        "window, confidence", "median_ms", "mean_ms", "p95_ms", "within_5cm", "applied"
    );
    let sigma = timtam_core::survey::CoarseSigma {
        axial_m: 0.5,
        traverse_m: 0.2,
        theta_rad: 3f64.to_radians(),
    };
    let mut runs: Vec<(String, timtam_core::params::RefineParams)> = Vec::new();
    for (axial, traverse) in [(0.5, 0.25), (1.0, 0.5), (2.0, 1.0)] {
        let mut p = params.refine.clone();
        p.axial_m = axial;
        p.traverse_m = traverse;
        runs.push((
            format!("±{axial} x ±{traverse} m, {}", p.confidence.name()),
            p,
        ));
    }
    for kind in timtam_core::params::ConfidenceKind::ALL {
        let mut p = timtam_core::refine::sigma_window(&params.refine, &sigma);
        p.confidence = kind;
        p.threshold = kind.default_threshold();
        runs.push((
            format!(
                "3 sigma (±{:.1} x ±{:.1} m x ±{:.0}°), {}",
                p.axial_m,
                p.traverse_m,
                p.rot_rad.to_degrees(),
                kind.name()
            ),
            p,
        ));
    }
    for (label, p) in &runs {
        let mut times = Vec::new();
        let (mut good, mut applied) = (0, 0);
        pool.install(|| {
            for ((f, coarse, gt), image) in queries.iter().zip(&images) {
                let Some(level) = map.level(&f.level) else {
                    continue;
                };
                let start = Instant::now();
                let r = timtam_core::refine::refine(
                    level,
                    map.resolution_m,
                    image,
                    survey.camera(f),
                    *coarse,
                    p,
                    &params.mosaic,
                    SearchOptions::default(),
                );
                times.push(start.elapsed().as_secs_f64() * 1e3);
                good += (r.refined.distance(gt) < 0.05) as usize;
                applied += r.applied as usize;
            }
        });
        let Some(t) = timtam_core::evaluate::Stats::of(&times) else {
            continue;
        };
        println!(
            "{label:>34} {:>10.1} {:>9.1} {:>9.1} {:>11} {:>8}",
            t.median, t.mean, t.p95, good, applied
        );
    }
    Ok(())
}

/// `timtam bench refine --exhaustive-check`: the fast search against the exhaustive one
/// on every query: how often they agree within one pixel and one heading step.
pub fn refine_agreement(survey_path: &std::path::Path, width_m: f64, height_m: f64) -> Result<()> {
    use rayon::prelude::*;
    use timtam_core::refine::SearchOptions;
    let (survey, params, map) = refine_setup(survey_path, width_m, height_m)?;
    let queries: Vec<_> = survey
        .usable_frames(timtam_core::Role::Query)
        .filter_map(|(_, f)| Some((f, f.coarse?)))
        .collect();
    let r = params.mosaic.resolution_m;
    let rows: Vec<(String, bool, f64, f64, String)> = queries
        .par_iter()
        .filter_map(|(f, coarse)| {
            let level = map.level(&f.level)?;
            let image = timtam_core::imageio::load_gray(&survey.image_path(f)).ok()?;
            let camera = survey.camera(f);
            let t = Instant::now();
            let fast = timtam_core::refine::refine(
                level,
                r,
                &image,
                camera,
                *coarse,
                &params.refine,
                &params.mosaic,
                SearchOptions::default(),
            );
            let fast_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let full = timtam_core::refine::refine(
                level,
                r,
                &image,
                camera,
                *coarse,
                &params.refine,
                &params.mosaic,
                SearchOptions {
                    exhaustive: true,
                    ..SearchOptions::default()
                },
            );
            let full_ms = t.elapsed().as_secs_f64() * 1e3;
            let same = fast.refined.distance(&full.refined) <= 1.5 * r
                && timtam_core::geometry::angle_diff(fast.refined.theta, full.refined.theta).abs()
                    <= 1.5 * params.refine.rot_step_rad;
            let detail = format!(
                "fast ({:.3}, {:.3}, {:.2}°) score {:.3} confidence {:.3}; exhaustive ({:.3}, {:.3}, {:.2}°) score {:.3}",
                fast.refined.x,
                fast.refined.y,
                fast.refined.theta.to_degrees(),
                fast.score,
                fast.confidence,
                full.refined.x,
                full.refined.y,
                full.refined.theta.to_degrees(),
                full.score
            );
            Some((f.frame_id.clone(), same, fast_ms, full_ms, detail))
        })
        .collect();
    let agree = rows.iter().filter(|r| r.1).count();
    for (id, _, fast, full, detail) in rows.iter().filter(|r| !r.1) {
        println!(
            "  {id}: fast and exhaustive differ (fast {fast:.0} ms, exhaustive {full:.0} ms): {detail}"
        );
    }
    let median = |k: fn(&(String, bool, f64, f64, String)) -> f64, digits: usize| {
        let values: Vec<f64> = rows.iter().map(k).collect();
        timtam_core::evaluate::or_none_text(timtam_core::evaluate::Stats::of(&values), |s| {
            format!("{:.digits$} ms", s.median)
        })
    };
    println!(
        "{agree}/{} queries agree ({}) within one pixel and one heading step; median {} fast, {} exhaustive",
        rows.len(),
        timtam_core::evaluate::or_none_text(
            timtam_core::evaluate::fraction(agree, rows.len()),
            |f| format!("{:.1}%", 100.0 * f)
        ),
        median(|r| r.2, 1),
        median(|r| r.3, 0),
    );
    Ok(())
}

/// The survey, parameters (with the matched footprint) and built map the refinement
/// benchmarks run on.
fn refine_setup(
    survey_path: &std::path::Path,
    width_m: f64,
    height_m: f64,
) -> Result<(
    timtam_core::Survey,
    timtam_core::params::Params,
    timtam_core::refine::RefineMap,
)> {
    let survey = timtam_core::Survey::load(survey_path)
        .with_context(|| format!("loading {}", survey_path.display()))?;
    let mut params = timtam_core::params::Params::default();
    params.refine.query_width_m = width_m;
    params.refine.query_height_m = height_m;
    let (mut built, _) = timtam_core::pipeline::build_in_memory(
        &survey,
        &params,
        &mut |_| {},
        &AtomicBool::new(false),
    )?;
    let map = timtam_core::refine::RefineMap::from_built(&mut built, params.mosaic.resolution_m)?;
    Ok((survey, params, map))
}
