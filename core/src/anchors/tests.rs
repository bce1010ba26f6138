use super::*;
use crate::geometry::angle_diff;
use crate::survey::AnchorPose;

fn frame(i: usize, odom: Pose2) -> Frame {
    Frame::odometry_only(format!("f{i}"), i as f64, odom)
}

/// A curved true path, and odometry with a scale error and a heading bias.
fn drifting(n: usize) -> (Vec<Pose2>, Vec<Frame>) {
    let mut truth = vec![Pose2::new(5.0, -2.0, 0.3)];
    let mut odom = vec![Pose2::IDENTITY];
    for k in 1..n {
        let step = Pose2::new(0.5, 0.0, 0.01 * ((k as f64) / 10.0).sin());
        truth.push(truth[k - 1] * step);
        let measured = Pose2::new(0.5 * 1.02, 0.0, step.theta + 0.0002);
        odom.push(odom[k - 1] * measured);
    }
    let frames = odom.iter().enumerate().map(|(i, o)| frame(i, *o)).collect();
    (truth, frames)
}

/// RMS distance of solved poses from the truth.
fn rms_error(poses: &[Option<Pose2>], truth: &[Pose2]) -> f64 {
    (poses
        .iter()
        .zip(truth)
        .map(|(p, t)| p.unwrap().distance(t).powi(2))
        .sum::<f64>()
        / truth.len() as f64)
        .sqrt()
}

fn anchor(frames: &[Frame], truth: &[Pose2], i: usize, heading: bool) -> Anchor {
    Anchor {
        sigma: None,
        frame_id: frames[i].frame_id.clone(),
        pose: AnchorPose {
            x: truth[i].x,
            y: truth[i].y,
            theta: heading.then_some(truth[i].theta),
        },
    }
}

#[test]
fn no_anchor_keeps_odometry() {
    let (_, frames) = drifting(20);
    let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
    assert_eq!(r.alignment, Alignment::Odometry);
    assert_eq!(r.world_from_vehicle[7], frames[7].odom);
}

#[test]
fn one_anchor_is_a_rigid_alignment() {
    let (truth, frames) = drifting(20);
    let r = solve_reference_poses(
        &frames,
        &[anchor(&frames, &truth, 5, true)],
        &AdjustmentNoise::default(),
    );
    assert_eq!(r.alignment, Alignment::Rigid);
    let p = r.world_from_vehicle[5].unwrap();
    assert!(p.distance(&truth[5]) < 1e-9 && angle_diff(p.theta, truth[5].theta).abs() < 1e-9);
    // Relative poses are odometry's.
    let rel = r.world_from_vehicle[5]
        .unwrap()
        .between(&r.world_from_vehicle[6].unwrap());
    let odo = frames[5].odom.unwrap().between(&frames[6].odom.unwrap());
    assert!((rel.x - odo.x).abs() < 1e-9 && (rel.theta - odo.theta).abs() < 1e-9);
    // A lone heading-free anchor only translates.
    let r = solve_reference_poses(
        &frames,
        &[anchor(&frames, &truth, 5, false)],
        &AdjustmentNoise::default(),
    );
    let p = r.world_from_vehicle[5].unwrap();
    assert!(p.distance(&truth[5]) < 1e-9);
    assert!(angle_diff(p.theta, frames[5].odom.unwrap().theta).abs() < 1e-12);
}

#[test]
fn several_anchors_spread_the_drift() {
    let (truth, frames) = drifting(400);
    let anchors: Vec<Anchor> = [0, 100, 200, 300, 399]
        .iter()
        .map(|&i| anchor(&frames, &truth, i, i % 200 == 0))
        .collect();
    let rigid = solve_reference_poses(&frames, &anchors[..1], &AdjustmentNoise::default());
    let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    assert!(
        matches!(r.alignment, Alignment::LeastSquares { .. }),
        "{:?}",
        r.alignment
    );
    let (before, after) = (
        rms_error(&rigid.world_from_vehicle, &truth),
        rms_error(&r.world_from_vehicle, &truth),
    );
    assert!(
        after < 0.1 * before && after < 0.05,
        "rigid {before} m, adjusted {after} m"
    );
    for a in &anchors {
        let i: usize = a.frame_id[1..].parse().unwrap();
        assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.03);
    }
}

#[test]
fn realistic_drift_raises_no_outlier() {
    let (truth, frames) = drifting(400);
    let anchors: Vec<Anchor> = (0..400)
        .step_by(40)
        .map(|i| anchor(&frames, &truth, i, true))
        .collect();
    let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    assert!(
        r.warnings.is_empty() && r.skipped.is_empty(),
        "{:?}",
        r.warnings
    );
    assert_eq!(r.anchors_used, anchors.len());
}

#[test]
fn an_odometry_spike_is_skipped_as_an_outlier() {
    let (truth, mut frames) = drifting(60);
    for (i, dx) in [(0, 300.0), (10, 1e7), (30, -500.0), (31, -500.0), (59, 1e6)] {
        if let Some(o) = frames[i].odom.as_mut() {
            o.x += dx;
        }
    }
    let anchors = [1, 20, 40, 50].map(|i| anchor(&frames, &truth, i, true));
    let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    let skipped: Vec<&str> = r.skipped.iter().map(|s| s.frame_id.as_str()).collect();
    assert_eq!(
        skipped,
        ["f0", "f10", "f30", "f31", "f59"],
        "{:?}",
        r.skipped
    );
    assert!(
        r.skipped[1]
            .reason
            .contains("odometry outlier: jumps 10000000"),
        "{}",
        r.skipped[1].reason
    );
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    for i in [9, 11, 29, 32, 58] {
        assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.15);
    }
    assert!(r.world_from_vehicle[10].is_none());
}

#[test]
fn a_gap_in_time_allows_a_longer_step() {
    let (_, mut frames) = drifting(30);
    for (k, f) in frames.iter_mut().enumerate().skip(15) {
        f.time_s = k as f64 + 20.0;
        if let Some(o) = f.odom.as_mut() {
            o.y += 40.0;
        }
    }
    let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
    assert!(
        r.skipped.is_empty() && r.warnings.is_empty(),
        "{:?}",
        r.warnings
    );
}

#[test]
fn a_jump_that_stays_is_warned_about() {
    let (_, mut frames) = drifting(30);
    for f in &mut frames[15..] {
        if let Some(o) = f.odom.as_mut() {
            o.y += 40.0;
        }
    }
    let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
    assert!(r.skipped.is_empty());
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(
        r.warnings[0].location.contains("`f14` to `f15`"),
        "{}",
        r.warnings[0]
    );
    assert!(
        r.warnings[0].message.contains("40.0 m"),
        "{}",
        r.warnings[0]
    );
}

#[test]
fn an_anchor_far_from_its_neighbours_is_left_out() {
    let (truth, frames) = drifting(200);
    let mut anchors: Vec<Anchor> = [0, 40, 80, 120, 160, 199]
        .iter()
        .map(|&i| anchor(&frames, &truth, i, true))
        .collect();
    anchors[2].pose.y += 1000.0;
    // A heading off by half a turn is as wrong.
    anchors[4].pose.theta = anchors[4].pose.theta.map(|t| t + 3.0);
    let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    let flagged: Vec<&str> = r.warnings.iter().map(|w| w.location.as_str()).collect();
    assert_eq!(flagged.len(), 2, "{:?}", r.warnings);
    assert!(flagged.contains(&"anchor `f80`") && flagged.contains(&"anchor `f160`"));
    assert!(
        r.warnings
            .iter()
            .all(|w| w.message.contains("left out as an outlier"))
    );
    assert_eq!(r.anchors_used, 4);
    for i in [80, 160] {
        assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.5);
    }
}

#[test]
fn two_anchors_that_disagree_are_both_kept_and_reported() {
    let (truth, frames) = drifting(100);
    let mut anchors = [0, 99].map(|i| anchor(&frames, &truth, i, false));
    anchors[1].pose.x += 300.0;
    let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    assert_eq!(r.anchors_used, 2);
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(
        r.warnings[0].message.contains("no other anchor says which"),
        "{}",
        r.warnings[0]
    );
}

/// Registrations of each frame with the next, from the truth with a little noise.
fn registrations(truth: &[Pose2], wrong: Option<usize>) -> Vec<Registration> {
    let mut rng = crate::rng::Rng::new(3);
    (0..truth.len() - 1)
        .map(|k| {
            let z = truth[k].between(&truth[k + 1]);
            let mut z = Pose2::new(z.x + rng.gauss(0.0005), z.y + rng.gauss(0.0005), z.theta);
            if wrong == Some(k) {
                z.x += 0.2;
            }
            Registration {
                pair: crate::register::Pair {
                    from: k,
                    to: k + 1,
                    loop_closure: false,
                },
                from_from_to: z,
                sigma_m: 0.0007,
                sigma_across_m: 0.0007,
                sigma_rad: 0.0005,
                confidence: 0.5,
                score: 10.0,
                depth_step: None,
            }
        })
        .collect()
}

#[test]
fn registrations_outvote_a_slip_and_a_wrong_edge() {
    let (truth, mut frames) = drifting(120);
    // Wheel slip over frames 50 to 60: odometry reports 60 % of the motion.
    let mut odom = frames[0].odom.unwrap();
    let increments: Vec<Pose2> = frames
        .windows(2)
        .map(|w| w[0].odom.unwrap().between(&w[1].odom.unwrap()))
        .collect();
    for (k, inc) in increments.iter().enumerate() {
        let factor = if (50..60).contains(&k) { 0.6 } else { 1.0 };
        odom = odom * Pose2::new(inc.x * factor, inc.y * factor, inc.theta);
        frames[k + 1].odom = Some(odom);
    }
    let anchors = [0, 40, 80, 119].map(|i| anchor(&frames, &truth, i, true));
    let rms = |r: &ReferencePoses| rms_error(&r.world_from_vehicle, &truth);
    let odometry_only = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    let edges = registrations(&truth, Some(90));
    let r = solve_reference_poses_with(&frames, &anchors, &AdjustmentNoise::default(), &edges);
    let (before, after) = (rms(&odometry_only), rms(&r));
    println!(
        "odometry and anchors {:.1} mm RMS, with registrations {:.2} mm",
        before * 1e3,
        after * 1e3
    );
    assert!(
        before > 0.05,
        "the slip bends the odometry-only map: {before}"
    );
    assert!(after < 0.005, "{after}");
    // The wrong registration and the slipping odometry are the edges that disagree.
    let disagreeing: Vec<&EdgeResidual> = r.edges.iter().filter(|e| e.disagrees()).collect();
    assert!(
        disagreeing
            .iter()
            .any(|e| e.kind == EdgeKind::Registration && e.from == "f90" && e.weight < 0.01)
    );
    assert!(
        disagreeing
            .iter()
            .any(|e| e.kind == EdgeKind::Odometry && e.from == "f55")
    );
    assert!(
        disagreeing
            .iter()
            .all(|e| e.kind == EdgeKind::Odometry || e.from == "f90")
    );
}

#[test]
fn a_reviewer_can_reject_or_force_an_edge() {
    let (truth, frames) = drifting(60);
    let anchors = [0, 59].map(|i| anchor(&frames, &truth, i, true));
    let edges = registrations(&truth, Some(30));
    let key = (EdgeKind::Registration, "f30".to_string(), "f31".to_string());
    let solve = |review: Option<EdgeReview>| {
        let reviews: EdgeReviews = review.map(|r| (key.clone(), r)).into_iter().collect();
        solve_reference_poses_reviewed(
            &frames,
            &anchors,
            &AdjustmentNoise::default(),
            &edges,
            &reviews,
        )
    };
    let (free, rejected, accepted) = (
        solve(None),
        solve(Some(EdgeReview::Rejected)),
        solve(Some(EdgeReview::Accepted)),
    );
    let edge = |r: &ReferencePoses| r.edges.iter().find(|e| e.key() == key).cloned().unwrap();
    assert!(edge(&free).disagrees() && edge(&free).weight < 0.01);
    assert_eq!(
        (edge(&rejected).weight, edge(&rejected).review),
        (0.0, Some(EdgeReview::Rejected))
    );
    assert!(
        !edge(&rejected).disagrees(),
        "a reviewed edge is no longer listed"
    );
    // Forced in at full weight, the wrong edge bends the map by centimetres.
    let (r_free, r_accepted) = (
        rms_error(&free.world_from_vehicle, &truth),
        rms_error(&accepted.world_from_vehicle, &truth),
    );
    assert!(r_accepted > 3.0 * r_free, "{r_free} {r_accepted}");
    assert!(rms_error(&rejected.world_from_vehicle, &truth) < 0.005);
}

#[test]
fn registrations_without_anchors_correct_odometry_in_its_frame() {
    let (truth, frames) = drifting(60);
    let r = solve_reference_poses_with(
        &frames,
        &[],
        &AdjustmentNoise::default(),
        &registrations(&truth, None),
    );
    // The first frame stays where odometry put it; the shape follows the images.
    assert!(
        r.world_from_vehicle[0]
            .unwrap()
            .distance(&frames[0].odom.unwrap())
            < 1e-6
    );
    let start = truth[0].between(&truth[59]);
    let solved = r.world_from_vehicle[0]
        .unwrap()
        .between(&r.world_from_vehicle[59].unwrap());
    assert!(
        start.distance(&solved) < 0.03,
        "{}",
        start.distance(&solved)
    );
}

#[test]
fn cameras_at_one_instant_share_a_pose() {
    let (truth, mut frames) = drifting(10);
    let mut twin = frames[4].clone();
    twin.frame_id = "twin".into();
    twin.camera = 1;
    frames.push(twin);
    let r = solve_reference_poses(
        &frames,
        &[
            anchor(&frames, &truth, 0, true),
            anchor(&frames, &truth, 9, true),
        ],
        &AdjustmentNoise::default(),
    );
    assert_eq!(r.world_from_vehicle[4], r.world_from_vehicle[10]);
}

#[test]
fn the_odometry_s_scale_error_and_heading_drift_are_estimated_with_the_poses() {
    // 1 km of odometry 2 % long with a heading bias of 0.0004 rad/m, anchored every
    // 500 m: uncalibrated, the bias bows the run by metres between the anchors.
    let (truth, frames) = drifting(2001);
    let anchors: Vec<Anchor> = [0, 1000, 2000]
        .iter()
        .map(|&i| anchor(&frames, &truth, i, i == 0))
        .collect();
    let calibrated = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
    let k = calibrated.odometry_calibration.expect("calibrated");
    assert!(
        (k.scale_error - (1.0 / 1.02 - 1.0)).abs() < 2e-4,
        "scale error {}",
        k.scale_error
    );
    assert!(
        (k.heading_drift_rad_per_m + 0.0002 / (0.5 * 1.02)).abs() < 2e-6,
        "heading drift {}",
        k.heading_drift_rad_per_m
    );
    let plain = solve_reference_poses(
        &frames,
        &anchors,
        &AdjustmentNoise {
            odometry_calibration: None,
            ..AdjustmentNoise::default()
        },
    );
    assert!(plain.odometry_calibration.is_none());
    let (with, without) = (
        rms_error(&calibrated.world_from_vehicle, &truth),
        rms_error(&plain.world_from_vehicle, &truth),
    );
    assert!(with < 0.01 && without > 1.0, "{with} m against {without} m");
    // The odometry edges' residuals are against the calibrated steps: all small.
    assert!(
        calibrated
            .edges
            .iter()
            .filter(|e| e.kind == EdgeKind::Odometry)
            .all(|e| e.residual_mm < 1.0),
    );
}

#[test]
fn close_anchors_estimate_the_scale_and_hold_the_drift() {
    // 40 m of odometry 2 % long, registrations of the true motion, exact anchors 20 m
    // apart: the scale is estimated, the drift held (anchors closer than 100 m), and
    // the odometry's length no longer pushes the ends off their anchors.
    let (truth, frames) = drifting(81);
    let anchors: Vec<Anchor> = [0, 40, 80]
        .iter()
        .map(|&i| anchor(&frames, &truth, i, i == 0))
        .collect();
    let edges: Vec<Registration> = registrations(&truth, None)
        .into_iter()
        .map(|r| Registration {
            from_from_to: truth[r.pair.from].between(&truth[r.pair.to]),
            ..r
        })
        .collect();
    let solved = solve_reference_poses_with(&frames, &anchors, &AdjustmentNoise::default(), &edges);
    let k = solved.odometry_calibration.expect("calibrated");
    assert!(
        !k.heading_drift_estimated && k.heading_drift_rad_per_m == 0.0,
        "{k:?}"
    );
    assert!((k.scale_error - (1.0 / 1.02 - 1.0)).abs() < 2e-3, "{k:?}");
    let uncalibrated = solve_reference_poses_with(
        &frames,
        &anchors,
        &AdjustmentNoise {
            odometry_calibration: None,
            ..AdjustmentNoise::default()
        },
        &edges,
    );
    let off_anchor = |r: &ReferencePoses| {
        [0, 80]
            .iter()
            .map(|&i| r.world_from_vehicle[i].unwrap().distance(&truth[i]))
            .fold(0.0, f64::max)
    };
    let (with, without) = (off_anchor(&solved), off_anchor(&uncalibrated));
    println!("ends off their anchors: {with} m calibrated, {without} m not");
    assert!(
        with < 0.5e-3 && without > 1e-3,
        "{with} m against {without} m"
    );
}

#[test]
fn registrations_scaled_along_the_path_are_given_their_length_by_anchors_and_odometry() {
    // 40 m, registrations of the true motion 1 % short at the start and 0.6 % long at
    // the end, linearly between (a depth wrong by that much), anchors at the ends and
    // the middle: unscaled, the chain bends between its anchors; with three knots, 20 m
    // apart, the solve finds the scale along the path and the poses are the truth's.
    let (truth, frames) = drifting(81);
    let anchors: Vec<Anchor> = [0, 40, 80]
        .iter()
        .map(|&i| anchor(&frames, &truth, i, i == 0))
        .collect();
    // The scale at a place on the path, in frames (half a metre each).
    let scale_of = |frames: f64| 0.99 + 0.016 * frames / 80.0;
    let edges: Vec<Registration> = registrations(&truth, None)
        .into_iter()
        .map(|r| {
            let z = truth[r.pair.from].between(&truth[r.pair.to]);
            let k = scale_of((r.pair.from + r.pair.to) as f64 / 2.0);
            Registration {
                from_from_to: Pose2::new(z.x * k, z.y * k, z.theta),
                ..r
            }
        })
        .collect();
    let noise = AdjustmentNoise::default();
    let plain = solve_reference_poses_with(&frames, &anchors, &noise, &edges);
    let at: Vec<Option<ScaleAt>> = edges
        .iter()
        .map(|e| {
            let middle = (e.pair.from + e.pair.to) as f64 / 2.0 / 40.0;
            let lower = (middle.floor() as usize).min(1);
            Some(ScaleAt {
                lower,
                upper: lower + 1,
                t: middle - lower as f64,
            })
        })
        .collect();
    let knots = ScaleKnots {
        runs: std::iter::once(0..3).collect(),
        prior_sigma: 0.01,
        step_sigma: 1.0,
    };
    let (scaled, factors) = solve_reference_poses_scaled(
        &frames,
        &anchors,
        &noise,
        &edges,
        &EdgeReviews::new(),
        &at,
        &knots,
    );
    let (before, after) = (
        rms_error(&plain.world_from_vehicle, &truth),
        rms_error(&scaled.world_from_vehicle, &truth),
    );
    println!("poses {before} m RMS unscaled, {after} m scaled; factors {factors:?}");
    assert_eq!(factors.len(), 3);
    for (knot, factor) in factors.iter().enumerate() {
        let undone = factor * scale_of(40.0 * knot as f64);
        assert!((undone - 1.0).abs() < 3e-4, "knot {knot}: {factors:?}");
    }
    // What is left is the registrations' own noise (0.5 mm a step).
    assert!(
        after < before / 10.0 && after < 2e-3,
        "{after} m against {before} m"
    );
    // Without knots, the same solve as before, to the bit.
    let (none, no_factors) = solve_reference_poses_scaled(
        &frames,
        &anchors,
        &noise,
        &edges,
        &EdgeReviews::new(),
        &[],
        &ScaleKnots::NONE,
    );
    assert!(no_factors.is_empty());
    assert_eq!(none.world_from_vehicle, plain.world_from_vehicle);
}
