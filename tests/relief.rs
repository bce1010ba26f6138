//! The back's relief estimated from the overlap (spec §4.3.1), on rendered rock backs:
//! the heights against the simulated back's, and the map it straightens.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::anchors::ReferencePoses;
use timtam_core::params::Params;
use timtam_core::pipeline::reference_pose_error;
use timtam_core::relief::Relief;
use timtam_core::simulate::{SimConfig, level_ceiling, read_truth, simulate};

fn poses(survey: &Survey, params: &Params) -> ReferencePoses {
    timtam_tests::solve_poses(survey, params)
}

/// The estimated heights against the simulated back's over the cells estimated, both
/// taken from their mean there (the nominal plane is the back's mean): RMS, cells.
fn relief_error(survey: &Survey, relief: &[Option<Relief>]) -> (f64, usize) {
    let truth = read_truth(&survey.root).expect("simulation.json");
    let levels = survey.levels();
    let mut pairs = Vec::new();
    for (level, relief) in levels.iter().zip(relief) {
        let Some(relief) = relief else { continue };
        let ceiling = level_ceiling(&truth.config, level.as_deref().unwrap_or(""), None);
        for j in 0..relief.height {
            for i in 0..relief.width {
                let h = relief.heights_m[j * relief.width + i];
                if h.is_finite() {
                    let [x, y] = relief.cell_centre(i, j);
                    pairs.push((h as f64, ceiling.relief(x, y)));
                }
            }
        }
    }
    let n = pairs.len().max(1) as f64;
    let (me, mt) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (e, t)| (a + e / n, b + t / n));
    let sq: f64 = pairs
        .iter()
        .map(|(e, t)| ((e - me) - (t - mt)).powi(2))
        .sum();
    if std::env::var_os("TIMTAM_RELIEF_SURVEY").is_some() {
        let (et, tt) = pairs.iter().fold((0.0, 0.0), |(a, b), (e, t)| {
            (a + (e - me) * (t - mt), b + (t - mt) * (t - mt))
        });
        let k = et / tt;
        let rest: f64 = pairs
            .iter()
            .map(|(e, t)| ((e - me) - k * (t - mt)).powi(2))
            .sum();
        println!(
            "heights = {k:.3} x truth, {:.2} mm RMS beside that",
            (rest / n).sqrt() * 1e3
        );
    }
    if std::env::var_os("TIMTAM_RELIEF_SURVEY").is_some() {
        println!(
            "a grid of these cells through the truth's own heights: {:.2} mm RMS between its nodes",
            grid_floor(survey, relief) * 1e3
        );
    }
    if std::env::var_os("TIMTAM_RELIEF_DEBUG").is_some() {
        println!(
            "estimated mean {:.2} mm, truth's {:.2} mm",
            me * 1e3,
            mt * 1e3
        );
    }
    ((sq / n).sqrt(), pairs.len())
}

/// What a relief grid cannot hold: the simulated back's heights at the grid's nodes,
/// interpolated bilinearly as a relief is read, against the back at points between
/// them (RMS over four points a cell estimated, metres). Sharp over-break steps and bumps
/// a few decimetres across put this floor under any estimate on the grid.
fn grid_floor(survey: &Survey, relief: &[Option<Relief>]) -> f64 {
    let truth = read_truth(&survey.root).expect("simulation.json");
    let (mut sum, mut n) = (0.0, 0.0_f64);
    for (level, relief) in survey.levels().iter().zip(relief) {
        let Some(relief) = relief else { continue };
        let ceiling = level_ceiling(&truth.config, level.as_deref().unwrap_or(""), None);
        let c = relief.cell_m;
        for j in 0..relief.height {
            for i in 0..relief.width {
                if !relief.heights_m[j * relief.width + i].is_finite() {
                    continue;
                }
                let [x0, y0] = relief.cell_centre(i, j);
                for (fx, fy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.5, 0.5)] {
                    let node = |a: f64, b: f64| ceiling.relief(x0 + a * c, y0 + b * c);
                    let between = (1.0 - fx) * (1.0 - fy) * node(0.0, 0.0)
                        + fx * (1.0 - fy) * node(1.0, 0.0)
                        + (1.0 - fx) * fy * node(0.0, 1.0)
                        + fx * fy * node(1.0, 1.0);
                    sum += (between - ceiling.relief(x0 + fx * c, y0 + fy * c)).powi(2);
                    n += 1.0;
                }
            }
        }
    }
    (sum / n.max(1.0)).sqrt()
}

/// Prints the figures of a survey given by `TIMTAM_RELIEF_SURVEY` (for measuring by
/// hand; `TIMTAM_RELIEF_PARAMS` names a parameters file, else the defaults with the
/// relief on); passes without one.
#[test]
fn figures_of_a_given_survey() {
    let Some(root) = std::env::var_os("TIMTAM_RELIEF_SURVEY") else {
        return;
    };
    let survey = Survey::load(std::path::Path::new(&root)).expect("loads");
    let mut plane = Params::default();
    plane.relief.estimate = false;
    let flat = poses(&survey, &plane);
    let params = match std::env::var_os("TIMTAM_RELIEF_PARAMS") {
        Some(path) => Params::load(std::path::Path::new(&path)).expect("parameters"),
        None => with_relief(),
    };
    let t = std::time::Instant::now();
    let rough = poses(&survey, &params);
    let (rms, cells) = relief_error(&survey, &rough.relief);
    println!(
        "plane: {}\nrelief: {} ({:.1} s)\nrelief {:.2} mm RMS from the truth over {cells} cells ({:.1} mm RMS height)",
        reference_pose_error(&survey, &flat).unwrap().describe(),
        reference_pose_error(&survey, &rough).unwrap().describe(),
        t.elapsed().as_secs_f64(),
        rms * 1e3,
        rough.relief_summary.as_ref().map_or(0.0, |s| s.rms_mm),
    );
}

fn simulated(rock_m: f64, relief_m: f64) -> (tempfile::TempDir, Survey) {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed: 3,
        length_m: 20.0,
        ceiling_rock_m: rock_m,
        ceiling_relief_m: relief_m,
        anchor_sigma_m: 0.0,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    (dir, survey)
}

fn with_relief() -> Params {
    let mut params = Params::default();
    params.relief.estimate = true;
    params
}

#[test]
fn a_rock_back_s_relief_is_estimated_straightens_the_map_and_is_written_with_it() {
    let (_dir, survey) = simulated(0.05, 0.0);
    let plane = poses(&survey, &Params::default());
    let rough = poses(&survey, &with_relief());
    let plane_error = reference_pose_error(&survey, &plane).unwrap();
    let rough_error = reference_pose_error(&survey, &rough).unwrap();
    let (rms, cells) = relief_error(&survey, &rough.relief);
    let height = rough.relief_summary.as_ref().unwrap().rms_mm;
    // A rough level is not settled on the first round's coarse cells.
    assert_eq!(rough.relief_summary.as_ref().unwrap().rounds, 3);
    println!(
        "plane {}, relief {}; relief {:.2} mm from the truth over {cells} cells, {height:.1} mm RMS",
        plane_error.describe(),
        rough_error.describe(),
        rms * 1e3
    );
    // The back's 5 cm is found to within 8 mm on this procedural ceiling (3.3 mm under a
    // 3 cm rock back on a photographed one), wherever frames overlap.
    assert!(cells > 5_000, "{cells}");
    assert!(rms < 0.010, "{rms}");
    assert!((35.0..65.0).contains(&height), "{height}");
    // The plane bends the map; the relief straightens it.
    assert!(
        rough_error.rms < 0.2 * plane_error.rms,
        "{rough_error:?} against {plane_error:?}"
    );

    // The map carries it: `relief.png` with its world file, read back as it was.
    let out = tempfile::tempdir().unwrap();
    let report = timtam_core::pipeline::build_map(
        &survey,
        &with_relief(),
        out.path(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds");
    let map = timtam_core::map::Map::load(out.path()).expect("loads");
    let level = map
        .manifest
        .levels
        .iter()
        .find(|l| l.relief.is_some())
        .expect("a level with its relief");
    let layer = level.relief.as_ref().unwrap();
    assert_eq!((layer.step_m, layer.offset), (0.0001, 32768));
    assert!(
        out.path()
            .join(layer.file.replace(".png", ".pgw"))
            .is_file()
    );
    let read = map.read_relief(level).unwrap().unwrap();
    let index = survey
        .levels()
        .iter()
        .position(|l| *l == level.level)
        .unwrap();
    let built = report.poses.relief[index].as_ref().unwrap();
    assert_eq!(
        (read.width, read.height, read.c0, read.q0),
        (built.width, built.height, built.c0, built.q0)
    );
    for (a, b) in read.heights_m.iter().zip(&built.heights_m) {
        assert_eq!(a.is_finite(), b.is_finite());
        if a.is_finite() {
            assert!((a - b).abs() <= 0.000_051, "{a} {b}");
        }
    }
    // What the gate's calibration builds its held-out mosaics on: the same back.
    let by_level = map.relief_by_level(&survey.levels()).unwrap();
    assert_eq!(by_level.len(), report.poses.relief.len());
    for (read, built) in by_level.iter().zip(&report.poses.relief) {
        assert_eq!(
            read.as_ref().map(|r| r.estimated()),
            built.as_ref().map(|r| r.estimated())
        );
    }
    let folder = layer.file.split('/').next().unwrap();
    check_relief_geotiff(&map, &read, folder);

    // The queries are placed again on the back: nearer the truth than on the plane.
    let on_back = timtam_core::refine::RefineMap::from_map(&map).unwrap();
    let mut on_plane = timtam_core::refine::RefineMap::from_map(&map).unwrap();
    on_plane.levels.iter_mut().for_each(|l| l.relief = None);

    // The Rerun recording lays the mosaic on the back it was projected onto and draws
    // the relief as its own surface; on the plane the mosaic is flat.
    let spread = |rmap: &timtam_core::refine::RefineMap| {
        let rrd = out.path().join("map.rrd");
        let input = timtam_core::export::rerun::RecordingInput {
            survey: &survey,
            poses: &report.poses,
            map: rmap,
            rssi: None,
            results: &[],
            surfaces: &[],
        };
        timtam_core::export::rerun::save_rrd(&rrd, &input).unwrap();
        let meshes = timtam_tests::rrd_meshes(&rrd, "/world/");
        // Per layer, over its meshes (one per tile and level): the vertices and the
        // largest spread of heights within one mesh.
        let layer = |name: &str| -> (usize, f32) {
            meshes
                .iter()
                .filter(|(entity, _)| entity.split('/').nth(3) == Some(name))
                .map(|(_, (z, _))| {
                    let top = z.iter().fold(f32::MIN, |a, &b| a.max(b));
                    (z.len(), top - z.iter().fold(f32::MAX, |a, &b| a.min(b)))
                })
                .fold((0, 0.0), |(n, s), (m, t)| (n + m, s.max(t)))
        };
        let ((mosaic, spread), (relief, relief_spread)) = (layer("mosaic"), layer("relief"));
        assert!(mosaic > 0);
        (spread, (relief > 0).then_some((relief, relief_spread)))
    };
    let (on_back_spread, relief_surface) = spread(&on_back);
    let (on_plane_spread, no_surface) = spread(&on_plane);
    println!("recorded: mosaic heights over {on_back_spread:.3} m, relief {relief_surface:?}");
    assert!(on_back_spread > 0.1, "{on_back_spread}");
    assert_eq!((on_plane_spread, no_surface), (0.0, None));
    let (vertices, relief_spread) = relief_surface.unwrap();
    let estimated: usize = on_back
        .levels
        .iter()
        .filter_map(|l| l.relief.as_ref())
        .map(|r| r.estimated())
        .sum();
    assert_eq!(vertices, estimated);
    // The mosaic's vertices sit between the cells' centres, so its spread is smaller.
    assert!(relief_spread >= on_back_spread, "{relief_spread}");
    let refined = |rmap: &timtam_core::refine::RefineMap, params: &Params| {
        let noise = timtam_core::evaluate::CoarseNoise::default();
        timtam_core::pipeline::refine_queries(
            &survey,
            rmap,
            params,
            &timtam_core::pipeline::CoarseSource::Survey(&noise, Default::default()),
            &|_, _| {},
            &AtomicBool::new(false),
        )
        .unwrap()
        .0
    };
    let median = |rmap: &timtam_core::refine::RefineMap| {
        let mut errors: Vec<f64> = refined(rmap, &with_relief())
            .iter()
            .filter(|r| r.applied)
            .filter_map(|r| Some(r.final_pose.distance(&r.gt?)))
            .collect();
        errors.sort_by(f64::total_cmp);
        assert!(errors.len() >= 8, "{}", errors.len());
        errors[errors.len() / 2]
    };
    let (back, plane) = (median(&on_back), median(&on_plane));
    println!(
        "queries' median: {:.1} mm on the back, {:.1} mm on the plane",
        back * 1e3,
        plane * 1e3
    );
    assert!(back < 0.8 * plane && back < 0.005, "{back} against {plane}");
    // Where the gate is unsure of a fit on the plane, the window is searched again on
    // the back, where the query's own parallax no longer blunts it. With a threshold
    // no fit reaches, every query is searched again: the close fits' mean log-odds
    // rise on the back.
    let mut unsure = with_relief();
    unsure.refine.threshold = 1.0 - 1e-12;
    let log_odds = |rmap: &timtam_core::refine::RefineMap| {
        let close: Vec<f64> = refined(rmap, &unsure)
            .iter()
            .filter(|r| r.gt.is_some_and(|gt| r.refined.distance(&gt) < 0.02))
            .map(|r| (r.confidence / (1.0 - r.confidence).max(1e-12)).ln())
            .collect();
        assert!(close.len() >= 8, "{}", close.len());
        close.iter().sum::<f64>() / close.len() as f64
    };
    let (back_odds, plane_odds) = (log_odds(&on_back), log_odds(&on_plane));
    println!("close fits' mean log-odds: {back_odds:.2} on the back, {plane_odds:.2} on the plane");
    assert!(
        back_odds > plane_odds + 2.0,
        "{back_odds} against {plane_odds}"
    );
}

#[test]
fn a_flat_back_is_found_flat_and_keeps_the_map_on_the_plane() {
    let (_dir, survey) = simulated(0.0, 0.0);
    let plane = poses(&survey, &Params::default());
    let rough = poses(&survey, &with_relief());
    let summary = rough.relief_summary.as_ref().unwrap();
    println!("{summary:?}");
    // Every level's heights are the plane within their noise: the plane stands, and
    // the map is the plane's, pose for pose.
    assert_eq!(summary.plane_levels, survey.levels().len(), "{summary:?}");
    assert_eq!(summary.cells, 0);
    // Found flat on the first round's coarse cells, the finer rounds are not run.
    assert_eq!(summary.rounds, 1, "{summary:?}");
    assert!(summary.deviation_mm.iter().all(|&d| d < 3.0), "{summary:?}");
    assert!(rough.relief.iter().all(Option::is_none));
    assert_eq!(rough.world_from_vehicle, plane.world_from_vehicle);
}

/// What GDAL (through rasterio) reads of a float GeoTIFF: its type, nodata, placement
/// and the values where it has data; `None` without rasterio.
fn rasterio_reads_relief(tif: &std::path::Path) -> Option<serde_json::Value> {
    let script = r#"
import json, sys
try:
    import rasterio
    import numpy as np
except ImportError:
    print("MISSING")
    sys.exit(0)
with rasterio.open(sys.argv[1]) as d:
    band = d.read(1)
    t = d.transform
    data = band[band != d.nodata]
    print(json.dumps({
        "dtype": d.dtypes[0], "nodata": d.nodata, "width": d.width, "height": d.height,
        "x0": t.c, "y0": t.f, "a": t.a, "e": t.e,
        "count": int(data.size), "sum": float(data.astype(np.float64).sum()),
    }))
"#;
    timtam_tests::python_json(script, &[tif])
}

/// `export-geotiff` writes the relief as float32 metres that GDAL places and reads as
/// the map holds them.
fn check_relief_geotiff(map: &timtam_core::map::Map, relief: &Relief, level: &str) {
    let out = tempfile::tempdir().unwrap();
    let written =
        timtam_core::export::geotiff::write_map(map, out.path(), None, &|_, _| {}).unwrap();
    let tif = out.path().join(level).join("relief.tif");
    assert!(written.contains(&tif), "{written:?}");
    let Some(gdal) = rasterio_reads_relief(&tif) else {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "rasterio (GDAL) is not installed: CI must run the GeoTIFF check"
        );
        println!("skipped the relief GeoTIFF check: rasterio is not installed");
        return;
    };
    assert_eq!(gdal["dtype"], "float32", "{gdal}");
    assert_eq!(gdal["nodata"].as_f64(), Some(-9999.0), "{gdal}");
    assert_eq!(gdal["width"].as_u64(), Some(relief.width as u64));
    assert_eq!(gdal["height"].as_u64(), Some(relief.height as u64));
    let (x0, y0) = relief.origin();
    assert!((gdal["x0"].as_f64().unwrap() - x0).abs() < 1e-9, "{gdal}");
    assert!((gdal["y0"].as_f64().unwrap() - y0).abs() < 1e-9, "{gdal}");
    assert!((gdal["a"].as_f64().unwrap() - relief.cell_m).abs() < 1e-12);
    assert!((gdal["e"].as_f64().unwrap() + relief.cell_m).abs() < 1e-12);
    let finite: Vec<f64> = relief
        .heights_m
        .iter()
        .filter(|z| z.is_finite())
        .map(|&z| z as f64)
        .collect();
    assert_eq!(gdal["count"].as_u64(), Some(finite.len() as u64));
    let sum: f64 = finite.iter().sum();
    assert!((gdal["sum"].as_f64().unwrap() - sum).abs() < 1e-3 * finite.len() as f64 * 1e-3);
}

#[test]
fn a_later_run_is_aligned_on_the_back_of_a_map_with_its_relief() {
    let (_d1, day1) = simulated(0.05, 0.0);
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed: 3,
        day: 2,
        length_m: 20.0,
        ceiling_rock_m: 0.05,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).expect("simulates");
    let day2 = Survey::load(dir.path()).expect("loads");
    let inputs = [
        timtam_core::runs::RunInput::of(&day1),
        timtam_core::runs::RunInput::of(&day2),
    ];
    let out = tempfile::tempdir().unwrap();
    let params = with_relief();
    let report = timtam_core::runs::build_runs_map(
        &inputs,
        &params,
        out.path(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds");
    let run = &report.runs[1];
    assert!(run.registered, "{}", run.message);
    let registration = run.registration.as_ref().unwrap();
    let anchors: Vec<_> = registration.frames.iter().filter(|f| f.anchor).collect();
    let aligned = anchors.iter().filter(|f| f.aligned).count();
    let day1_error = reference_pose_error(&day1, report.runs[0].poses.as_ref().unwrap()).unwrap();
    let day2_error = reference_pose_error(&day2, run.poses.as_ref().unwrap()).unwrap();
    println!(
        "day 1 {}, day 2 {}; {aligned} of {} anchors aligned on the back",
        day1_error.describe(),
        day2_error.describe(),
        anchors.len()
    );
    assert!(
        aligned * 10 >= anchors.len() * 9,
        "{aligned} of {}",
        anchors.len()
    );
    assert!(day2_error.rms < 0.004, "{day2_error:?}");
}
