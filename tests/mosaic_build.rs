//! Build behaviour: parallel equals serial, spilling tiles changes nothing, levels
//! stacked above each other stay apart, several cameras go through their mounts.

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
    let mut inc = IncrementalBuild::new(&survey, &poses, &params);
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
