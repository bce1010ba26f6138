#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use crate::camera::{Camera, Intrinsics, Lens};
use crate::imageio::GrayImage;
use crate::simulate::markers::PaintedTag;

fn camera() -> Camera {
    Camera {
        id: "c".into(),
        intrinsics: Intrinsics::new(
            640,
            480,
            300.0,
            300.0,
            319.5,
            239.5,
            Lens::Pinhole([-0.2, 0.05, 0.0005, -0.0003, 0.0]),
        ),
        vehicle_from_camera: Pose2::new(0.1, -0.05, 0.02),
        ceiling_distance_m: 2.5,
    }
}

/// A noiseless frame of one tag on a grey ceiling; `mirror` paints it seen from the
/// wrong side.
fn frame(camera: &Camera, world_from_vehicle: &Pose2, tag: &PaintedTag, mirror: bool) -> GrayImage {
    let k = &camera.intrinsics;
    let mut image = GrayImage::new(k.width, k.height);
    for v in 0..k.height {
        for u in 0..k.width {
            let p = [u as f64, v as f64];
            let (Some(a), Some(b)) = (
                camera.pixel_to_world(world_from_vehicle, p),
                camera.pixel_to_world(world_from_vehicle, [p[0] + 1.0, p[1]]),
            ) else {
                continue;
            };
            let footprint = (a[0] - b[0]).hypot(a[1] - b[1]);
            let mut q = a;
            if mirror {
                let local = tag.world_from_tag.inverse().transform(a);
                q = tag.world_from_tag.transform([local[0], -local[1]]);
            }
            let albedo = tag.albedo(q[0], q[1], footprint, || 0.35).unwrap_or(0.35);
            image.set(u, v, (albedo * 230.0) as f32);
        }
    }
    image
}

fn settings(camera: &Camera) -> DetectorSettings {
    DetectorSettings::for_camera(camera, (0.25, 0.25))
}

#[test]
fn finds_the_tag_with_its_corners_in_the_tags_order() {
    let camera = camera();
    let vehicle = Pose2::new(2.0, 1.0, 0.4);
    for (k, heading) in [0.0, 1.2, 2.5, -2.0].into_iter().enumerate() {
        let centre = vehicle.transform([0.6 - 0.4 * k as f64, 0.3 * k as f64 - 0.4]);
        let tag = PaintedTag {
            id: 17 + 100 * k as u32,
            world_from_tag: Pose2::new(centre[0], centre[1], heading),
            size_m: 0.25,
        };
        let image = frame(&camera, &vehicle, &tag, false);
        let found = detect(&image, &camera, &settings(&camera));
        assert_eq!(found.len(), 1, "heading {heading}: {found:?}");
        assert_eq!(found[0].id, tag.id);
        // The first pass's quick search finds it too: its ring encloses its cells.
        let quick = DetectorSettings {
            enclosing_only: true,
            ..settings(&camera)
        };
        assert_eq!(detect(&image, &camera, &quick), found);
        // The first corner is the tag's top-left: (-4, -4) cells from its centre along
        // +x (theta) and +y (theta + pi/2). Turned or mirrored, this fails.
        let marker = Marker {
            marker_id: tag.id,
            family: crate::survey::MarkerFamily::Tag36h11,
            world_from_marker: tag.world_from_tag,
            size_m: 0.25,
            level: None,
        };
        for (c, w) in found[0].corners_px.iter().zip(marker.corners_in_world()) {
            let truth = camera.world_to_pixel(&vehicle, w).unwrap();
            let d = (c[0] - truth[0]).hypot(c[1] - truth[1]);
            assert!(d < 0.15, "heading {heading}: corner {c:?} vs {truth:?}");
        }
        // The vehicle pose the sighting implies.
        let (pose, rms) = vehicle_pose(&camera, &marker, &found[0], 1.0);
        assert!(rms < 0.001, "{rms}");
        assert!(
            (pose.x - vehicle.x).hypot(pose.y - vehicle.y) < 0.002,
            "{pose:?}"
        );
        assert!(wrap_angle(pose.theta - vehicle.theta).abs() < 0.005);
    }
}

#[test]
fn a_mirrored_tag_is_not_read() {
    let camera = camera();
    let vehicle = Pose2::new(0.0, 0.0, 0.0);
    let tag = PaintedTag {
        id: 5,
        world_from_tag: Pose2::new(0.2, 0.1, 0.3),
        size_m: 0.25,
    };
    let found = detect(
        &frame(&camera, &vehicle, &tag, true),
        &camera,
        &settings(&camera),
    );
    assert!(found.iter().all(|d| d.id != 5), "{found:?}");
    let found = detect(
        &frame(&camera, &vehicle, &tag, false),
        &camera,
        &settings(&camera),
    );
    assert_eq!(found.iter().map(|d| d.id).collect::<Vec<_>>(), [5]);
}

#[test]
fn procrustes_recovers_a_rigid_transform() {
    let truth = Pose2::new(1.0, -2.0, 0.7);
    let a = [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [-0.5, 0.3]];
    let b: Vec<[f64; 2]> = a.iter().map(|p| truth.transform(*p)).collect();
    let (t, rms) = procrustes(&a, &b);
    assert!(rms < 1e-12);
    assert!((t.x - truth.x).abs() < 1e-12 && (t.theta - truth.theta).abs() < 1e-12);
}

#[test]
fn codes_match_the_apriltag_layout() {
    // Tag 0's first data row as AprilTag's apriltag_to_image renders it (white = 1).
    let row: Vec<bool> = (1..7)
        .map(|c| tag36h11::cell_is_white(0, c, 1).unwrap())
        .collect();
    assert_eq!(row, [true, true, false, true, false, true]);
    assert!(tag36h11::cell_is_white(0, 0, 3) == Some(false));
    assert!(tag36h11::cell_is_white(587, 1, 1).is_none());
}

#[test]
fn dark_bits_match_the_comparison_pixel_by_pixel() {
    let mut rng = crate::rng::Rng::new(3);
    for _ in 0..200 {
        let pixels: [u8; 64] = std::array::from_fn(|_| rng.range(0.0, 256.0) as u8);
        let thresholds: [u8; 64] = std::array::from_fn(|_| rng.range(0.0, 256.0) as u8);
        let bits = components::dark_bits(&pixels, &thresholds);
        for k in 0..64 {
            assert_eq!((bits >> k) & 1 == 1, pixels[k] < thresholds[k], "bit {k}");
        }
    }
    assert_eq!(components::dark_bits(&[0; 64], &[1; 64]), u64::MAX);
    assert_eq!(components::dark_bits(&[1; 64], &[1; 64]), 0);
}

#[test]
fn the_first_pass_sees_each_tag_passage_even_with_a_slipping_wheel() {
    let camera = camera();
    let [reach_x, reach_y] = first_pass_box_m(&camera, 0.25);
    // The simulator's pinhole sees 6.7 m x 5.0 m of a ceiling 2.5 m up.
    assert!((2.6..3.1).contains(&reach_x), "{reach_x}");
    assert!((1.8..2.3).contains(&reach_y), "{reach_y}");
    // Forward, then sideways: a tag crossing the box stays whole over twice the reach;
    // every such stretch of the drive holds two first-pass frames, and one where the
    // odometry reports only 60 % of the motion.
    for (axis, reach) in [(0, reach_x), (1, reach_y)] {
        for (reported, least) in [(1.0, 2), (0.6, 1)] {
            let along = |i: usize| 0.1 * i as f64;
            let pose = |s: f64| match axis {
                0 => Pose2::new(s, 0.0, 0.0),
                _ => Pose2::new(0.0, s, 0.0),
            };
            let odom: Vec<Option<Pose2>> =
                (0..300).map(|i| Some(pose(reported * along(i)))).collect();
            let taken = first_pass_of_sequence(&camera, 0.25, &odom);
            let first: Vec<f64> = (0..300).filter(|&i| taken[i]).map(along).collect();
            assert!(first.len() < 300 / 4, "{} of 300 taken", first.len());
            let mut start = 0.0;
            while start + 2.0 * reach < along(299) {
                let seen = first
                    .iter()
                    .filter(|&&s| s >= start && s <= start + 2.0 * reach)
                    .count();
                assert!(
                    seen >= least,
                    "axis {axis}, {reported}: {seen} in {start} m + {}",
                    2.0 * reach
                );
                start += 0.05;
            }
        }
    }
    // Turning on the spot: a frame at least every 15 degrees.
    let odom: Vec<Option<Pose2>> = (0..90)
        .map(|i| Some(Pose2::new(0.0, 0.0, (2.0 * i as f64).to_radians())))
        .collect();
    let taken = first_pass_of_sequence(&camera, 0.25, &odom);
    let turns: Vec<usize> = (0..90).filter(|&i| taken[i]).collect();
    assert!(
        turns.windows(2).all(|w| 2 * (w[1] - w[0]) <= 15),
        "{turns:?}"
    );
    // Frames without odometry are all searched.
    assert_eq!(
        first_pass_of_sequence(&camera, 0.25, &[None; 5]),
        vec![true; 5]
    );
}
