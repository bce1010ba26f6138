//! Registration edges in the pose solve, on rendered simulations: a slipping wheel is
//! outvoted, and a featureless stretch falls back to odometry and says so.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::anchors::EdgeKind;
use timtam_core::params::Params;
use timtam_core::pipeline::{reference_pose_error, solve_poses};
use timtam_core::simulate::{SimConfig, simulate};

fn simulated(seed: u64, slip: bool) -> (tempfile::TempDir, Survey) {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed,
        length_m: 24.0,
        slip,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    (dir, survey)
}

fn poses(survey: &Survey, neighbours: u32) -> timtam_core::anchors::ReferencePoses {
    let mut params = Params::default();
    params.register.neighbours = neighbours;
    solve_poses(
        survey,
        &survey.all_anchors(),
        &Default::default(),
        &Default::default(),
        &params,
        &|_, _, _| {},
        &AtomicBool::new(false),
    )
}

#[test]
fn registration_outvotes_a_slipping_wheel() {
    let (_dir, survey) = simulated(21, true);
    let odometry = reference_pose_error(&survey, &poses(&survey, 0)).unwrap();
    let registered_poses = poses(&survey, 2);
    let registered = reference_pose_error(&survey, &registered_poses).unwrap();
    println!(
        "with slip: odometry and anchors {:.1} mm RMS ({:.1} max), registered {:.1} mm RMS ({:.1} max)",
        odometry.rms * 1e3,
        odometry.max * 1e3,
        registered.rms * 1e3,
        registered.max * 1e3
    );
    assert!(odometry.max > 0.1, "the slip bends the odometry-only map");
    assert!(
        registered.rms < 0.01 && registered.max < 0.025,
        "{registered:?}"
    );
    // The slipping odometry is what disagrees, and nothing else.
    let disagreeing: Vec<_> = registered_poses
        .edges
        .iter()
        .filter(|e| e.disagrees())
        .collect();
    assert!(!disagreeing.is_empty());
    assert!(
        disagreeing.iter().all(|e| e.kind == EdgeKind::Odometry),
        "{disagreeing:?}"
    );
    let summary = registered_poses.registration.as_ref().unwrap();
    assert!(
        summary.edges as f64 > 0.9 * summary.pairs as f64,
        "{summary:?}"
    );
}

#[test]
fn a_featureless_stretch_keeps_odometry_and_says_so() {
    let (dir, survey) = simulated(22, false);
    // Plain shotcrete: six frames that see nothing but grey.
    let blank: Vec<String> = (10..16).map(|k| format!("r{k:05}")).collect();
    for id in &blank {
        let frame = survey.frames.iter().find(|f| &f.frame_id == id).unwrap();
        let camera = &survey.manifest.cameras[frame.camera].intrinsics;
        let grey = vec![120u8; (camera.width * camera.height) as usize];
        timtam_core::imageio::save_png_u8(
            &dir.path().join(&frame.image),
            camera.width,
            camera.height,
            &grey,
        )
        .unwrap();
    }
    let survey = Survey::load(dir.path()).unwrap();
    let solved = poses(&survey, 2);
    let warning = solved
        .warnings
        .iter()
        .find(|w| w.message.contains("registered to none of their neighbours"))
        .unwrap_or_else(|| panic!("{:?}", solved.warnings));
    assert!(warning.location.contains("r00010"), "{warning}");
    assert!(
        warning.message.contains("odometry alone places them"),
        "{warning}"
    );
    // They are still placed, from odometry between their registered neighbours.
    for id in &blank {
        let i = survey
            .frames
            .iter()
            .position(|f| &f.frame_id == id)
            .unwrap();
        let (p, gt) = (
            solved.world_from_vehicle[i].unwrap(),
            survey.frames[i].gt.unwrap(),
        );
        assert!(p.distance(&gt) < 0.05, "{id}: {} m", p.distance(&gt));
    }
}
