//! Build behaviour: parallel equals serial, spilling tiles changes nothing, levels
//! stacked above each other stay apart, several cameras go through their mounts.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::anchors::{AdjustmentNoise, solve_reference_poses};
use timtam_core::mosaic::{BuildOptions, IncrementalBuild, build_mosaics};
use timtam_core::params::{MosaicParams, Params};
use timtam_core::simulate::{SimConfig, simulate};
use timtam_core::survey::Survey;

/// Per level: its name and its `M`, `V`, `W` layers.
type Layers = Vec<(Option<String>, Vec<u8>, Vec<u8>, Vec<u16>)>;

fn layers(survey: &Survey, options: &BuildOptions) -> Layers {
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let mut built = build_mosaics(
        survey,
        &poses,
        options,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds");
    built
        .levels
        .iter_mut()
        .map(|l| {
            let (m, v, w) = l.read_rect(l.bounds).expect("reads");
            (l.level.clone(), m, v, w)
        })
        .collect()
}

#[test]
fn parallel_build_equals_serial_and_spilling_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        &SimConfig {
            seed: 21,
            length_m: 20.0,
            // Every other frame of the default: the frames still overlap, and the
            // builds compared are as many pixels smaller.
            reference_spacing_m: 1.0,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .unwrap();
    let survey = Survey::load(dir.path()).unwrap();
    let params = MosaicParams::default();
    let parallel = layers(&survey, &BuildOptions::new(params.clone()));
    let serial = layers(
        &survey,
        &BuildOptions {
            parallel: false,
            chunk: 1,
            ..BuildOptions::new(params.clone())
        },
    );
    assert!(parallel == serial, "parallel and serial builds differ");
    let tiny = MosaicParams {
        tile_px: 64,
        max_resident_tiles: 16,
        ..params
    };
    let spilled = layers(&survey, &BuildOptions::new(tiny));
    assert!(
        spilled == parallel,
        "a build that spills tiles to disk differs"
    );
    // The incremental build (the studio's growing mosaic) ends in the same layers,
    // whatever the step size.
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let mut inc = IncrementalBuild::new(&survey, &poses, &params).expect("plans");
    let mut touched = 0;
    for n in [1, 7, 3].iter().cycle() {
        if inc.done() == inc.total() {
            break;
        }
        touched += inc.step(*n).expect("steps").len();
    }
    assert_eq!(touched, inc.total());
    let incremental: Layers = inc
        .into_built()
        .levels
        .iter_mut()
        .map(|l| {
            let (m, v, w) = l.read_rect(l.bounds).expect("reads");
            (l.level.clone(), m, v, w)
        })
        .collect();
    assert!(incremental == parallel, "the incremental build differs");
}

#[test]
fn levels_stay_apart_and_three_cameras_build() {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed: 22,
        length_m: 20.0,
        cameras: 3,
        reference_spacing_m: 1.0,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).unwrap();
    let survey = Survey::load(dir.path()).unwrap();
    assert_eq!(survey.manifest.cameras.len(), 3);
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let options = BuildOptions::new(Params::default().mosaic);
    let built = build_mosaics(
        &survey,
        &poses,
        &options,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(built.levels.len(), 2);
    for level in &built.levels {
        let expected = survey
            .frames
            .iter()
            .filter(|f| f.role == timtam_core::Role::Reference && f.level == level.level)
            .count();
        assert_eq!(
            level.frames_added, expected,
            "each level takes exactly its own frames"
        );
    }
    // The two levels overlap in plan (the lower drift runs under the upper one), so a
    // shared mosaic would have mixed them.
    let (a, b) = (built.levels[0].bounds, built.levels[1].bounds);
    let overlap_c = (a.c0 + a.width as i64).min(b.c0 + b.width as i64) - a.c0.max(b.c0);
    let overlap_q = (a.q0 + a.height as i64).min(b.q0 + b.height as i64) - a.q0.max(b.q0);
    assert!(overlap_c > 0 && overlap_q > 0, "levels overlap in plan");
    // Side cameras widen the footprint beyond the middle camera's 4 m.
    let upper = built
        .levels
        .iter()
        .find(|l| l.level.as_deref() == Some("L1"))
        .unwrap();
    assert!(
        upper.bounds.height as f64 * 0.01 > 5.5,
        "three cameras see {} m across",
        upper.bounds.height as f64 * 0.01
    );
}

#[test]
fn progress_reports_every_frame_and_cancel_stops() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        &SimConfig {
            seed: 23,
            length_m: 20.0,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .unwrap();
    let survey = Survey::load(dir.path()).unwrap();
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let options = BuildOptions::new(MosaicParams::default());
    let mut seen = Vec::new();
    build_mosaics(
        &survey,
        &poses,
        &options,
        &mut |p| seen.push((p.done, p.rect)),
        &AtomicBool::new(false),
    )
    .unwrap();
    let refs = survey
        .frames
        .iter()
        .filter(|f| f.role == timtam_core::Role::Reference)
        .count();
    assert_eq!(seen.len(), refs);
    assert!(
        seen.iter()
            .enumerate()
            .all(|(i, (done, rect))| *done == i + 1 && !rect.is_empty())
    );
    let cancel = AtomicBool::new(true);
    let r = build_mosaics(&survey, &poses, &options, &mut |_| {}, &cancel);
    assert!(matches!(r, Err(timtam_core::mosaic::BuildError::Cancelled)));
}

/// A level with frames `spacing_px` apart along x (one 40×30 px frame each).
fn sparse_level(frames: usize, spacing_px: i64) -> timtam_core::mosaic::BuiltMap {
    use timtam_core::grid::PixelRect;
    use timtam_core::mosaic::{BuiltMap, LevelMosaic, TileStore};
    use timtam_core::preprocess::PreparedFrame;
    let mut level = LevelMosaic::new(None, 0.01, 10.0, TileStore::in_memory(256, usize::MAX));
    for k in 0..frames {
        let rect = PixelRect {
            c0: k as i64 * spacing_px,
            q0: -10,
            width: 40,
            height: 30,
        };
        let frame = PreparedFrame {
            rect,
            value: vec![100 + k as u8; 1200],
            valid: vec![1; 1200],
        };
        level.add_frame(&frame).expect("adds");
    }
    BuiltMap {
        levels: vec![level],
        frames_used: frames,
        skipped: Vec::new(),
    }
}

fn tile_files(dir: &std::path::Path) -> Vec<String> {
    let mut names = Vec::new();
    for layer in ["mosaic", "validity", "weight"] {
        let Ok(entries) = std::fs::read_dir(dir.join("tiles").join(layer)) else {
            continue;
        };
        for e in entries {
            names.push(format!(
                "{layer}/{}",
                e.expect("entry").file_name().to_string_lossy()
            ));
        }
    }
    names.sort();
    names
}

#[test]
fn large_levels_export_tiles_and_a_rebuild_replaces_them_whole() {
    use timtam_core::map::write_map;
    let dir = tempfile::tempdir().unwrap();
    let params = Params::default();
    let info = serde_json::json!({});
    // Three frames 5 000 px apart: 10 040 px wide, over the export threshold; each
    // frame lies in two tile rows (q -10..20), so six tiles.
    let manifest = write_map(
        dir.path(),
        &mut sparse_level(3, 5000),
        "s",
        &params,
        info.clone(),
        None,
        &[],
    )
    .expect("writes");
    let tiles = manifest.levels[0].tiles.as_ref().expect("tiled");
    assert_eq!(tiles.count, 6);
    let level_dir = dir
        .path()
        .join(&tiles.dir)
        .parent()
        .expect("level folder")
        .to_path_buf();
    let first = tile_files(&level_dir);
    assert_eq!(first.len(), 3 * 6 * 2, "{first:?}");
    // The tile PNG holds the frame: its value where the frame was, 0 elsewhere.
    let tile = timtam_core::imageio::load_gray(
        &level_dir.join("tiles/mosaic").join(
            first
                .iter()
                .find(|n| n.starts_with("mosaic/") && n.ends_with(".png"))
                .expect("a mosaic tile")
                .trim_start_matches("mosaic/"),
        ),
    )
    .expect("decodes");
    assert!(tile.data.iter().any(|&x| x != 0));
    // A rebuild with two frames 9 000 px apart: the old tiles of the middle frame go.
    write_map(
        dir.path(),
        &mut sparse_level(2, 9000),
        "s",
        &params,
        info.clone(),
        None,
        &[],
    )
    .expect("writes");
    let second = tile_files(&level_dir);
    assert_eq!(second.len(), 3 * 4 * 2, "{second:?}");
    // A small map has no tiles folder at all.
    let manifest = write_map(
        dir.path(),
        &mut sparse_level(2, 100),
        "s",
        &params,
        info,
        None,
        &[],
    )
    .expect("writes");
    assert!(manifest.levels[0].tiles.is_none());
    assert!(!level_dir.join("tiles").exists());
    assert!(level_dir.join("mosaic.png").exists());
    // Nothing of the staging is left.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Nor beside it (the staging folder is a sibling of the map folder).
    let name = dir
        .path()
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    let siblings: Vec<_> = std::fs::read_dir(dir.path().parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!(".{name}.")))
        .collect();
    assert!(siblings.is_empty(), "{siblings:?}");
}

#[test]
fn a_map_json_naming_files_outside_its_folder_or_bad_parameters_is_refused() {
    let survey = Survey::load(&timtam_tests::sample_survey()).expect("loads");
    let dir = tempfile::tempdir().unwrap();
    timtam_core::pipeline::build_map(
        &survey,
        &timtam_tests::params_without_registration(),
        dir.path(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds");
    let path = dir.path().join("map.json");
    let good: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert!(timtam_core::map::Map::load(dir.path()).is_ok());
    let cases: [(&str, serde_json::Value, &str); 5] = [
        (
            "/levels/0/layers/mosaic",
            "../../etc/x.png".into(),
            "`levels[0].layers.mosaic`",
        ),
        (
            "/levels/1/layers/weight",
            "/tmp/w.png".into(),
            "`levels[1].layers.weight`",
        ),
        (
            "/params/mosaic/resolution_m",
            0.0.into(),
            "`params.mosaic.resolution_m`",
        ),
        (
            "/params/mosaic/l_patch",
            20.into(),
            "`params.mosaic.l_patch`",
        ),
        (
            "/params/refine/threshold",
            7.into(),
            "`params.refine.threshold`",
        ),
    ];
    for (pointer, value, field) in cases {
        let mut doc = good.clone();
        *doc.pointer_mut(pointer).expect("the key exists") = value;
        std::fs::write(&path, doc.to_string()).unwrap();
        let e = timtam_core::map::Map::load(dir.path())
            .expect_err(pointer)
            .to_string();
        assert!(
            e.contains("map.json") && e.contains(field),
            "{pointer}: {e}"
        );
    }
}

#[test]
fn a_layer_of_the_wrong_size_is_named() {
    let survey = Survey::load(&timtam_tests::sample_survey()).expect("loads");
    let dir = tempfile::tempdir().unwrap();
    let report = timtam_core::pipeline::build_map(
        &survey,
        &timtam_tests::params_without_registration(),
        dir.path(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds");
    let level = &report.manifest.levels[1];
    timtam_core::imageio::save_png_u8(&dir.path().join(&level.layers.validity), 5, 4, &[0; 20])
        .expect("writes");
    let map = timtam_core::map::Map::load(dir.path()).expect("loads");
    let e = map.read_layers(level).expect_err("wrong size").to_string();
    assert!(
        e.contains(&level.layers.validity) && e.contains("the layer is 5x4"),
        "{e}"
    );
}
