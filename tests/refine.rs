//! Refinement of query poses against the mosaic (`paper_sad` pyramid search) on the
//! bundled sample survey.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::params::Params;
use timtam_core::pipeline::build_in_memory;
use timtam_core::refine::{RefineMap, SearchOptions, refine};
use timtam_core::{Role, Survey};

#[test]
fn refinement_reduces_the_error_of_simulated_coarse_estimates() {
    let Fixture {
        survey,
        map,
        params,
    } = fixture();
    let (mut coarse_sum, mut final_sum, mut refined_sum, mut n, mut applied, mut harmful) =
        (0.0, 0.0, 0.0, 0, 0, 0);
    for f in survey.frames.iter().filter(|f| f.role == Role::Query) {
        let (Some(coarse), Some(gt)) = (f.coarse, f.gt) else {
            continue;
        };
        let Some(level) = map.level(&f.level) else {
            continue;
        };
        let image = timtam_core::imageio::load_gray(&survey.image_path(f)).expect("decodes");
        let result = refine(
            level,
            map.resolution_m,
            &image,
            survey.camera(f),
            coarse,
            &params.refine,
            &params.mosaic,
            SearchOptions::default(),
        );
        let (ec, ef, er) = (
            coarse.distance(&gt),
            result.final_pose.distance(&gt),
            result.refined.distance(&gt),
        );
        println!(
            "{}: coarse {ec:.3} m, refined {er:.3} m, applied {} (confidence {:.3}, score {:.1})",
            f.frame_id, result.applied, result.confidence, result.score
        );
        coarse_sum += ec;
        final_sum += ef;
        refined_sum += er;
        n += 1;
        applied += result.applied as usize;
        harmful += (result.applied && ef > ec) as usize;
    }
    let n = n as f64;
    println!(
        "{n} queries: mean coarse {:.3} m, refined {:.3} m, final {:.3} m, {applied} applied, {harmful} harmful",
        coarse_sum / n,
        refined_sum / n,
        final_sum / n
    );
    assert!(
        final_sum < 0.2 * coarse_sum,
        "mean error reduction below 80%"
    );
    assert_eq!(harmful, 0, "no refinement applied makes a query worse");
    assert!(
        refined_sum / n < 0.05,
        "the best fit lands within centimetres"
    );
}

struct Fixture {
    survey: Survey,
    map: RefineMap,
    params: Params,
}

/// The sample and its map built with the default parameters, once for the tests that
/// refine against it (they only read it).
fn fixture() -> &'static Fixture {
    static FIXTURE: std::sync::OnceLock<Fixture> = std::sync::OnceLock::new();
    FIXTURE.get_or_init(|| {
        let survey = Survey::load(&timtam_tests::sample_survey()).expect("sample loads");
        let params = Params::default();
        let (mut built, _) =
            build_in_memory(&survey, &params, &mut |_| {}, &AtomicBool::new(false))
                .expect("builds");
        let map = RefineMap::from_built(&mut built, params.mosaic.resolution_m).expect("layers");
        Fixture {
            survey,
            map,
            params,
        }
    })
}

/// Refines the sample's first upper-level query from `coarse`, with its image passed
/// through `edit`.
fn refine_first(
    fx: &Fixture,
    coarse: Option<timtam_core::Pose2>,
    edit: &dyn Fn(&mut timtam_core::imageio::GrayImage),
) -> (timtam_core::refine::Refinement, timtam_core::Pose2) {
    let f = fx
        .survey
        .frames
        .iter()
        .find(|f| f.role == Role::Query && f.level.as_deref() == Some("L1"))
        .expect("a query");
    refine_query(fx, &f.frame_id, coarse, &fx.params.refine, edit)
}

/// Refines query `id` of the sample from `coarse` (its own where None) with `params`,
/// its image passed through `edit`; returns the refinement and the ground truth.
fn refine_query(
    fx: &Fixture,
    id: &str,
    coarse: Option<timtam_core::Pose2>,
    params: &timtam_core::params::RefineParams,
    edit: &dyn Fn(&mut timtam_core::imageio::GrayImage),
) -> (timtam_core::refine::Refinement, timtam_core::Pose2) {
    let f = fx
        .survey
        .frames
        .iter()
        .find(|f| f.frame_id == id)
        .expect("the query");
    let mut image = timtam_core::imageio::load_gray(&fx.survey.image_path(f)).expect("decodes");
    edit(&mut image);
    let level = fx.map.level(&f.level).expect("level");
    let coarse = coarse.unwrap_or(f.coarse.expect("coarse"));
    let r = refine(
        level,
        fx.map.resolution_m,
        &image,
        fx.survey.camera(f),
        coarse,
        params,
        &fx.params.mosaic,
        SearchOptions::default(),
    );
    (r, f.gt.expect("gt"))
}

/// The default refinement with the calibrated confidence at 0.9.
fn calibrated(params: &timtam_core::params::RefineParams) -> timtam_core::params::RefineParams {
    timtam_core::params::RefineParams {
        confidence: timtam_core::params::ConfidenceKind::Calibrated,
        threshold: 0.9,
        ..params.clone()
    }
}

#[test]
fn a_query_far_outside_the_fixed_window_is_found_within_its_sigmas() {
    let fx = fixture();
    let (_, gt) = refine_query(fx, "q00016", None, &fx.params.refine, &|_| {});
    // 2.5 m along its heading and 0.2 m across, with a 1 m axial sigma.
    let [dx, dy] = gt.rotate([2.5, 0.2]);
    let coarse = timtam_core::Pose2::new(gt.x + dx, gt.y + dy, gt.theta + 0.01);
    let sigma = timtam_core::survey::CoarseSigma {
        axial_m: 1.0,
        traverse_m: 0.2,
        theta_rad: 2f64.to_radians(),
    };
    let fixed = calibrated(&fx.params.refine);
    let (r, _) = refine_query(fx, "q00016", Some(coarse), &fixed, &|_| {});
    assert!(
        r.refined.distance(&gt) > 0.5,
        "the fixed ±1 m window cannot reach it"
    );
    assert!(!r.applied, "nor is a fit in it applied: {}", r.confidence);
    let wide = timtam_core::refine::sigma_window(&fixed, &sigma);
    assert!((wide.axial_m - 3.0).abs() < 1e-12 && (wide.traverse_m - 0.6).abs() < 1e-12);
    let (r, _) = refine_query(fx, "q00016", Some(coarse), &wide, &|_| {});
    assert!(
        r.applied && r.refined.distance(&gt) < 0.02,
        "found within 3 sigma: {:.3} m off, confidence {:.3}",
        r.refined.distance(&gt),
        r.confidence
    );
}

#[test]
fn a_heading_error_beyond_the_fixed_window_is_found_within_its_sigmas() {
    let fx = fixture();
    let (_, gt) = refine_query(fx, "q00016", None, &fx.params.refine, &|_| {});
    let coarse = timtam_core::Pose2::new(gt.x + 0.1, gt.y - 0.05, gt.theta + 7f64.to_radians());
    let sigma = timtam_core::survey::CoarseSigma {
        axial_m: 0.2,
        traverse_m: 0.1,
        theta_rad: 3f64.to_radians(),
    };
    let fixed = calibrated(&fx.params.refine);
    let (r, _) = refine_query(fx, "q00016", Some(coarse), &fixed, &|_| {});
    let heading_off = |p: timtam_core::Pose2| {
        timtam_core::geometry::angle_diff(p.theta, gt.theta)
            .abs()
            .to_degrees()
    };
    assert!(
        heading_off(r.refined) > 3.5 && !r.applied,
        "±3° cannot turn 7°: {:.2}° off, applied {}",
        heading_off(r.refined),
        r.applied
    );
    let wide = timtam_core::refine::sigma_window(&fixed, &sigma);
    let (r, _) = refine_query(fx, "q00016", Some(coarse), &wide, &|_| {});
    assert!(
        r.applied && r.refined.distance(&gt) < 0.02 && heading_off(r.refined) < 0.3,
        "found within ±9°: {:.3} m, {:.2}° off, confidence {:.3}",
        r.refined.distance(&gt),
        heading_off(r.refined),
        r.confidence
    );
}

#[test]
fn the_calibrated_confidence_falls_as_the_query_degrades() {
    let fx = fixture();
    let params = calibrated(&fx.params.refine);
    // The query blended step by step with a fixed pattern of noise.
    let mut noise = timtam_core::rng::Rng::new(5);
    let pattern: Vec<f64> = (0..640 * 480).map(|_| noise.uniform()).collect();
    let mut previous = f64::INFINITY;
    let mut confidences = Vec::new();
    for step in 0..6 {
        let alpha = step as f64 * 0.18;
        let (r, gt) = refine_query(fx, "q00016", None, &params, &|img| {
            for (v, n) in img.data.iter_mut().zip(&pattern) {
                *v = ((1.0 - alpha) * *v as f64 + alpha * n * u16::MAX as f64) as u16;
            }
        });
        confidences.push((alpha, r.confidence, r.refined.distance(&gt)));
        assert!(
            r.confidence <= previous + 1e-9,
            "not monotone: {confidences:?}"
        );
        previous = r.confidence;
    }
    assert!(
        confidences[0].1 >= 0.9,
        "the clean query is confident: {confidences:?}"
    );
    assert!(
        confidences.last().map_or(1.0, |c| c.1) < 0.5,
        "the degraded query is not: {confidences:?}"
    );
}

#[test]
fn queries_that_cannot_be_refined_are_not_applied() {
    let fx = fixture();
    // Far outside the map.
    let (r, _) = refine_first(
        fx,
        Some(timtam_core::Pose2::new(500.0, 500.0, 0.3)),
        &|_| {},
    );
    assert!(
        !r.applied && r.confidence == 0.0,
        "outside the map: {:?} {}",
        r.reason,
        r.confidence
    );
    assert!(r.reason.as_deref().unwrap_or("").contains("overlap"));
    // Beyond the dead end of the drift: too little of the query over the mosaic.
    let (r, _) = refine_first(fx, Some(timtam_core::Pose2::new(-6.0, 0.0, 0.0)), &|_| {});
    assert!(
        !r.applied,
        "beyond the dead end: confidence {}",
        r.confidence
    );
    // A lighting change never seen: the frame's contrast inverted.
    let (r, gt) = refine_first(fx, None, &|img| {
        for v in img.data.iter_mut() {
            *v = u16::MAX - *v;
        }
    });
    assert!(
        !r.applied || r.refined.distance(&gt) < 0.1,
        "a confident wrong answer: {:?}",
        r.refined
    );
    assert!(
        r.confidence < 0.5,
        "inverted lighting must not look confident: {}",
        r.confidence
    );
}

#[test]
fn a_featureless_ceiling_gives_no_confidence() {
    let fx = fixture();
    let f = fx
        .survey
        .frames
        .iter()
        .find(|f| f.role == Role::Query)
        .expect("a query");
    let coarse = f.coarse.expect("coarse");
    // A flat, fully valid mosaic around the query.
    let (c0, q0) = (
        (coarse.x / 0.01) as i64 - 600,
        (-coarse.y / 0.01) as i64 - 600,
    );
    let layers = timtam_core::map::LevelLayers {
        width: 1200,
        height: 1200,
        m: vec![127; 1_440_000],
        v: vec![1; 1_440_000],
        w: vec![5; 1_440_000],
    };
    let level = timtam_core::refine::RefineLevel::new(f.level.clone(), c0, q0, layers);
    let image = timtam_core::imageio::load_gray(&fx.survey.image_path(f)).expect("decodes");
    for (score, confidence) in timtam_core::params::ScoreKind::ALL
        .into_iter()
        .flat_map(|s| timtam_core::params::ConfidenceKind::ALL.map(|c| (s, c)))
    {
        let mut params = fx.params.refine.clone();
        params.score = score;
        params.confidence = confidence;
        if confidence == timtam_core::params::ConfidenceKind::Calibrated {
            params.threshold = 0.9;
        }
        let r = refine(
            &level,
            0.01,
            &image,
            fx.survey.camera(f),
            coarse,
            &params,
            &fx.params.mosaic,
            SearchOptions::default(),
        );
        assert!(
            !r.applied && r.confidence < 0.05,
            "{score}, {confidence:?}: confidence {} on a featureless ceiling",
            r.confidence
        );
    }
}

#[test]
fn zncc_refines_as_well_and_with_clearer_confidence() {
    let fx = fixture();
    let mut params = fx.params.refine.clone();
    params.score = timtam_core::params::ScoreKind::Zncc;
    let (mut sad_conf, mut zncc_conf, mut n) = (0.0, 0.0, 0.0);
    for f in fx
        .survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query)
        .step_by(3)
    {
        let (Some(coarse), Some(gt)) = (f.coarse, f.gt) else {
            continue;
        };
        let level = fx.map.level(&f.level).expect("level");
        let image = timtam_core::imageio::load_gray(&fx.survey.image_path(f)).expect("decodes");
        let camera = fx.survey.camera(f);
        let sad = refine(
            level,
            0.01,
            &image,
            camera,
            coarse,
            &fx.params.refine,
            &fx.params.mosaic,
            SearchOptions::default(),
        );
        let zncc = refine(
            level,
            0.01,
            &image,
            camera,
            coarse,
            &params,
            &fx.params.mosaic,
            SearchOptions::default(),
        );
        assert!(
            zncc.refined.distance(&gt) < 0.05,
            "{}: zncc best fit {:.3} m off",
            f.frame_id,
            zncc.refined.distance(&gt)
        );
        sad_conf += sad.confidence;
        zncc_conf += zncc.confidence;
        n += 1.0;
    }
    println!(
        "mean confidence: paper_sad {:.3}, zncc {:.3}",
        sad_conf / n,
        zncc_conf / n
    );
    assert!(zncc_conf > sad_conf);
}

/// The pyramid search finds the exhaustive search's best fit (within one pixel and one
/// heading step) on every query of the sample whose true pose lies in the window (where
/// it does not, neither search has a true match to find), in a window small enough for
/// the exhaustive search to stay quick. `timtam bench refine --exhaustive-check` runs
/// the same comparison on every query with the default window.
#[test]
fn fast_search_agrees_with_the_exhaustive_one() {
    let fx = fixture();
    let mut p = fx.params.refine.clone();
    p.axial_m = 0.6;
    p.traverse_m = 0.3;
    p.rot_rad = 3.0 * p.rot_step_rad;
    let r = fx.map.resolution_m;
    let mut checked = 0;
    for f in fx.survey.frames.iter().filter(|f| f.role == Role::Query) {
        let (Some(coarse), Some(gt), Some(level)) = (f.coarse, f.gt, fx.map.level(&f.level)) else {
            continue;
        };
        let truth = coarse.between(&gt);
        let inside = truth.x.abs() <= p.axial_m
            && truth.y.abs() <= p.traverse_m
            && truth.theta.abs() <= p.rot_rad + p.rot_step_rad;
        if !inside {
            continue;
        }
        let image = timtam_core::imageio::load_gray(&fx.survey.image_path(f)).expect("decodes");
        let search = |exhaustive| {
            refine(
                level,
                r,
                &image,
                fx.survey.camera(f),
                coarse,
                &p,
                &fx.params.mosaic,
                SearchOptions {
                    exhaustive,
                    ..SearchOptions::default()
                },
            )
        };
        let (fast, full) = (search(false), search(true));
        let heading = timtam_core::geometry::angle_diff(fast.refined.theta, full.refined.theta);
        assert!(
            fast.refined.distance(&full.refined) <= 1.5 * r
                && heading.abs() <= 1.5 * p.rot_step_rad,
            "{}: fast {:?} (score {:.3}) vs exhaustive {:?} (score {:.3})",
            f.frame_id,
            fast.refined,
            fast.score,
            full.refined,
            full.score
        );
        assert!(
            fast.score >= full.score - 1e-9,
            "{}: the exhaustive search finds the minimum",
            f.frame_id
        );
        checked += 1;
    }
    assert!(checked >= 6, "{checked} queries checked");
}

/// The candidate grid covers the whole window when the coarse heading turns it: at 45°
/// the window's corners reach further in x and y than its half-length.
#[test]
fn the_candidate_grid_covers_a_turned_window() {
    let fx = fixture();
    let (f, coarse) = fx
        .survey
        .frames
        .iter()
        .find_map(|f| Some((f, f.coarse?)).filter(|_| f.role == Role::Query))
        .expect("a query");
    let turned = timtam_core::Pose2::new(coarse.x, coarse.y, std::f64::consts::FRAC_PI_4);
    let image = timtam_core::imageio::load_gray(&fx.survey.image_path(f)).expect("decodes");
    let level = fx.map.level(&f.level).expect("level");
    let p = &fx.params.refine;
    let result = refine(
        level,
        fx.map.resolution_m,
        &image,
        fx.survey.camera(f),
        turned,
        p,
        &fx.params.mosaic,
        SearchOptions::default(),
    );
    let reach = (p.axial_m + p.traverse_m) * std::f64::consts::FRAC_1_SQRT_2;
    let s = &result.surface;
    for half in [s.half_x, s.half_y] {
        assert!(
            half as f64 * fx.map.resolution_m >= reach - 1e-9,
            "half-extent {half} px short of the turned window's {reach:.3} m"
        );
    }
    assert_eq!(s.nx, 2 * (s.half_x / s.stride as i64) as usize + 1);
}

#[test]
fn a_non_finite_coarse_pose_is_skipped_with_its_reason_not_refined() {
    // No coarse columns, and simulated coarse poses from a NaN sigma: every query is
    // skipped, saying why; nothing panics.
    let mut survey = Survey::load(&timtam_tests::sample_survey()).expect("sample loads");
    for f in survey.data.frames.iter_mut() {
        f.coarse = None;
    }
    let params = Params::default();
    let (mut built, _) =
        build_in_memory(&survey, &params, &mut |_| {}, &AtomicBool::new(false)).expect("builds");
    let map = RefineMap::from_built(&mut built, params.mosaic.resolution_m).expect("layers");
    let noise = timtam_core::evaluate::CoarseNoise {
        axial_m: f64::NAN,
        ..Default::default()
    };
    let (results, skipped) = timtam_core::pipeline::refine_queries(
        &survey,
        &map,
        &params,
        &timtam_core::pipeline::CoarseSource::Survey(&noise, Default::default()),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .expect("runs");
    assert!(results.is_empty());
    let queries = survey.usable_frames(Role::Query).count();
    assert_eq!(skipped.len(), queries);
    assert!(
        skipped.iter().all(|s| s.reason.contains("not finite")),
        "{skipped:?}"
    );
    // And the refinement itself refuses one.
    let f = survey
        .frames
        .iter()
        .find(|f| f.role == Role::Query)
        .unwrap();
    let image = timtam_core::imageio::load_gray(&survey.image_path(f)).expect("decodes");
    let level = map.level(&f.level).expect("its level");
    let r = refine(
        level,
        map.resolution_m,
        &image,
        survey.camera(f),
        timtam_core::Pose2::new(f64::INFINITY, 0.0, 0.0),
        &params.refine,
        &params.mosaic,
        SearchOptions::default(),
    );
    assert!(!r.applied && r.reason.is_some_and(|m| m.contains("not finite")));
}

#[test]
fn sigma_windows_follow_the_sigmas_within_their_bounds() {
    use timtam_core::refine::{SIGMA_WINDOW_MAX, SIGMA_WINDOW_MIN, sigma_window};
    use timtam_core::survey::CoarseSigma;
    let params = Params::default().refine;
    let sigma = |a, t, th| CoarseSigma {
        axial_m: a,
        traverse_m: t,
        theta_rad: th,
    };
    let w = sigma_window(&params, &sigma(0.5, 0.2, 3f64.to_radians()));
    assert!((w.axial_m - 1.5).abs() < 1e-12 && (w.traverse_m - 0.6).abs() < 1e-12);
    assert!((w.rot_rad - 9f64.to_radians()).abs() < 1e-12);
    // Tiny sigmas keep room for a runner-up and a heading step; absurd ones are capped.
    let w = sigma_window(&params, &sigma(0.0, 0.001, 0.0));
    assert_eq!(
        [w.axial_m, w.traverse_m],
        [SIGMA_WINDOW_MIN[0], SIGMA_WINDOW_MIN[1]]
    );
    assert!(w.rot_rad >= params.rot_step_rad && w.rot_rad >= SIGMA_WINDOW_MIN[2]);
    let w = sigma_window(&params, &sigma(900.0, 900.0, 3.0));
    assert_eq!([w.axial_m, w.traverse_m, w.rot_rad], SIGMA_WINDOW_MAX);
    // A sigma that is not a number leaves that axis' fixed half-width.
    let w = sigma_window(&params, &sigma(f64::NAN, 0.2, 0.01));
    assert_eq!(w.axial_m, params.axial_m);
    // window_sigmas scales it.
    let two = timtam_core::params::RefineParams {
        window_sigmas: 2.0,
        ..params.clone()
    };
    assert!((sigma_window(&two, &sigma(0.5, 0.2, 0.05)).axial_m - 1.0).abs() < 1e-12);
}
