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
        None,
    )
}

/// Every candidate pair of `survey` registered with `params`, from the poses odometry
/// and anchors give.
fn registered(survey: &Survey, params: &Params) -> timtam_core::register::RegistrationReport {
    use timtam_core::anchors::{AdjustmentNoise, solve_reference_poses};
    use timtam_core::register::{candidate_pairs, register_pairs};
    let guess = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let pairs = candidate_pairs(survey, &guess.world_from_vehicle, &params.register);
    register_pairs(
        survey,
        &guess.world_from_vehicle,
        &pairs,
        params,
        None,
        &|_, _| {},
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

/// The relief step reads the ceiling's depth from the registrations: summed along the
/// survey, the depth steps the affine misfits give follow the true relief under each
/// frame's registered patch (its sign included: a depth read the wrong way round bends
/// the map more than none).
#[test]
fn the_ceilings_depth_is_read_from_the_registrations() {
    use timtam_core::register::{REGISTER_PATCH_M, relief};
    let config = SimConfig {
        seed: 21,
        length_m: 24.0,
        // Twice the default relief, so that the depth is well above the steps' noise.
        ceiling_relief_m: 0.06,
        ..SimConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    simulate(&config, dir.path()).expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    let mut params = Params::default();
    params.register.flat_field = true;
    params.register.affine = false;
    params.register.relief = true;
    let registration = registered(&survey, &params);
    let depth = relief::depth_profile(&registration.edges, survey.frames.len());
    // The truth: the relief's mean over each frame's registered patch.
    let mut pairs_of_depths = Vec::new();
    for (frame, estimated) in survey.frames.iter().zip(&depth) {
        let (Some(estimated), Some(gt)) = (estimated, frame.gt) else {
            continue;
        };
        let camera = &survey.manifest.cameras[frame.camera];
        let world_from_camera = gt * camera.vehicle_from_camera;
        let ceiling = timtam_core::simulate::level_ceiling(
            &config,
            frame.level.as_deref().unwrap_or(""),
            None,
        );
        let n = 20;
        let mut sum = 0.0;
        for a in -n..=n {
            for b in -n..=n {
                let point_in_camera = [
                    REGISTER_PATCH_M[0] / 2.0 * a as f64 / n as f64,
                    REGISTER_PATCH_M[1] / 2.0 * b as f64 / n as f64,
                ];
                let [x, y] = world_from_camera.transform(point_in_camera);
                sum += ceiling.relief(x, y);
            }
        }
        pairs_of_depths.push((*estimated, sum / ((2 * n + 1) * (2 * n + 1)) as f64));
    }
    let frames = pairs_of_depths.len() as f64;
    assert!(
        frames > 0.8 * survey.frames.len() as f64 / 2.0,
        "{frames} frames with a depth"
    );
    let mean = |f: fn(&(f64, f64)) -> f64| pairs_of_depths.iter().map(f).sum::<f64>() / frames;
    let (mean_e, mean_t) = (mean(|p| p.0), mean(|p| p.1));
    let (mut ee, mut tt, mut et) = (0.0, 0.0, 0.0);
    for (e, t) in &pairs_of_depths {
        ee += (e - mean_e) * (e - mean_e);
        tt += (t - mean_t) * (t - mean_t);
        et += (e - mean_e) * (t - mean_t);
    }
    let correlation = et / (ee * tt).sqrt();
    let gain = et / tt;
    println!(
        "depth profile over {frames} frames: correlation {correlation:.2} with the truth, gain {gain:.2}, truth {:.1} mm RMS",
        (tt / frames).sqrt() * 1e3
    );
    // On this procedural ceiling the steps are noisier than on photographs, and the
    // prior (3 mm, the default relief's) shrinks the swing: the profile must follow
    // the truth, the right way up.
    assert!(correlation > 0.3, "correlation {correlation}");
    assert!((0.15..2.0).contains(&gain), "gain {gain}");
}

/// With the flat field and the affine step, each registration's heading is read
/// without the relief's bias and within the sigma it carries into the solve: on a
/// rendered run (procedural ceiling, the default 3 cm relief) the headings' errors
/// against the truth are about 0.20 mrad RMS with the misfit fitted over the
/// registered patch (3 m × 2.2 m; over twice that, with the search's rigid fits, they
/// were 0.10); the rigid fit alone 0.6.
#[test]
fn the_turned_headings_are_read_within_their_sigma() {
    let (_dir, survey) = simulated(21, false);
    let mut params = Params::default();
    params.register.flat_field = true;
    params.register.affine = true;
    params.register.relief = false;
    let registration = registered(&survey, &params);
    let (mut squared, mut normalised, mut n) = (0.0, 0.0, 0.0);
    for edge in &registration.edges {
        let (a, b) = (&survey.frames[edge.pair.from], &survey.frames[edge.pair.to]);
        let (Some(gt_a), Some(gt_b)) = (a.gt, b.gt) else {
            continue;
        };
        let error = edge.from_from_to.theta - gt_a.between(&gt_b).theta;
        squared += error * error;
        normalised += (error / edge.sigma_rad).powi(2);
        n += 1.0;
    }
    assert!(n > 100.0, "{n} registrations");
    let (rms, normalised_rms) = ((squared / n).sqrt(), (normalised / n).sqrt());
    println!(
        "turned headings over {n} registrations: {:.3} mrad RMS from the truth, {normalised_rms:.2} sigma RMS",
        rms * 1e3
    );
    assert!(rms < 0.25e-3, "{:.3} mrad RMS", rms * 1e3);
    assert!(
        (0.3..2.0).contains(&normalised_rms),
        "{normalised_rms:.2} sigma RMS"
    );
}

/// The sample's reference poses, bit for bit, and its registration summary, from a
/// build of `survey` into `out`.
fn built_into(
    survey: &Survey,
    out: &std::path::Path,
) -> (
    Vec<Option<[u64; 3]>>,
    timtam_core::register::RegistrationSummary,
    Vec<String>,
) {
    let report = timtam_core::pipeline::build_map(
        survey,
        &Params::default(),
        out,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let bits = report
        .poses
        .world_from_vehicle
        .iter()
        .map(|p| p.map(|p| [p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()]))
        .collect();
    let warnings = report
        .poses
        .warnings
        .iter()
        .map(|w| w.to_string())
        .collect();
    (bits, report.poses.registration.unwrap(), warnings)
}

#[test]
fn a_rebuild_takes_the_remembered_registrations_and_gives_the_fresh_poses_bit_for_bit() {
    use timtam_core::register::store::FILE_NAME;
    let dir = tempfile::tempdir().unwrap();
    let survey_dir = dir.path().join("survey");
    timtam_tests::copy_dir(&timtam_tests::sample_survey(), &survey_dir);
    let (map, fresh_map) = (dir.path().join("map"), dir.path().join("fresh"));
    let survey = Survey::load(&survey_dir).unwrap();
    let (first, summary, _) = built_into(&survey, &map);
    assert_eq!(summary.remembered, 0);
    assert!(summary.pairs > 100 && summary.edges > 100, "{summary:?}");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(map.join("map.json")).unwrap()).unwrap();
    assert_eq!(manifest["registrations"], FILE_NAME);
    assert!(map.join(FILE_NAME).is_file());
    // Unchanged: every pair remembered, the same poses.
    let (again, summary_again, _) = built_into(&survey, &map);
    assert_eq!(summary_again.remembered, summary.pairs);
    assert_eq!(again, first);
    // One anchor moved by 2 mm: every pair remembered (the seeds are odometry's), and
    // the poses those of a fresh build of the moved anchor.
    let anchors = survey_dir.join("anchors.csv");
    let text = std::fs::read_to_string(&anchors).unwrap();
    std::fs::write(&anchors, text.replacen("1.4988,", "1.5008,", 1)).unwrap();
    let moved = Survey::load(&survey_dir).unwrap();
    let (rebuilt, summary_moved, _) = built_into(&moved, &map);
    assert_eq!(summary_moved.remembered, summary.pairs);
    assert_ne!(rebuilt, first);
    let (fresh, summary_fresh, _) = built_into(&moved, &fresh_map);
    assert_eq!(summary_fresh.remembered, 0);
    assert_eq!(rebuilt, fresh);
    // A damaged file is not trusted: a warning names it, every pair is registered
    // again, and the poses are the fresh ones.
    let file = map.join(FILE_NAME);
    let mut bytes = std::fs::read(&file).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    std::fs::write(&file, bytes).unwrap();
    let (damaged, summary_damaged, warnings) = built_into(&moved, &map);
    assert_eq!(summary_damaged.remembered, 0);
    assert!(
        warnings
            .iter()
            .any(|w| w.contains(FILE_NAME) && w.contains("damaged")),
        "{warnings:?}"
    );
    assert_eq!(damaged, fresh);
}
