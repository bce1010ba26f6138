//! Fiducial markers on rendered simulations: tags painted at surveyed poses anchor the
//! map alone (no manual anchor), every tag seen whole is found with its id, a moved
//! marker is left out, and the corner order agrees with the AprilTag library's own
//! detector (and OpenCV's, turned by 180 degrees).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::markers::{MarkerStatus, detect_in_survey};
use timtam_core::params::Params;
use timtam_core::pipeline::reference_pose_error;
use timtam_core::simulate::{SimConfig, SimLens, simulate};

/// The 30 m survey with a tag every 4.3 m for the pinhole lens, simulated afresh once
/// per run of these tests (four tests read it, none writes to it) in cargo's folder
/// for test files, so nothing is left in the system's temporary folder.
fn pinhole_survey() -> &'static Path {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("markers-pinhole-seed5");
        let _ = std::fs::remove_dir_all(&dir);
        simulate(&config(SimLens::Pinhole, 30.0, 4.3), &dir).expect("simulates");
        dir
    })
}

fn simulated(lens: SimLens) -> tempfile::TempDir {
    simulated_with(lens, 30.0, 4.3)
}

fn simulated_with(lens: SimLens, length_m: f64, marker_spacing_m: f64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    simulate(&config(lens, length_m, marker_spacing_m), dir.path()).expect("simulates");
    dir
}

/// Seed 5, no manual anchors, a tag every `marker_spacing_m`.
fn config(lens: SimLens, length_m: f64, marker_spacing_m: f64) -> SimConfig {
    SimConfig {
        seed: 5,
        length_m,
        lens,
        marker_spacing_m: Some(marker_spacing_m),
        anchors: false,
        ..SimConfig::default()
    }
}

fn poses(survey: &Survey, params: &Params) -> timtam_core::anchors::ReferencePoses {
    timtam_tests::solve_poses(survey, params)
}

#[test]
fn markers_alone_anchor_the_map_to_millimetres() {
    for lens in [SimLens::Pinhole, SimLens::Fisheye] {
        let fisheye;
        let dir = match lens {
            SimLens::Pinhole => pinhole_survey(),
            _ => {
                fisheye = simulated(lens);
                fisheye.path()
            }
        };
        let survey = Survey::load(dir).unwrap();
        assert!(survey.all_anchors().is_empty() && survey.markers.len() >= 8);
        // Without the frames' registration: the markers alone hold the map.
        let poses = poses(&survey, &timtam_tests::params_without_registration());
        let error = reference_pose_error(&survey, &poses).unwrap();
        let markers = poses.markers.as_ref().unwrap();
        println!(
            "{lens:?}: {} ({} markers, {} anchors from markers)",
            error.describe(),
            markers.markers.len(),
            markers.anchors_used()
        );
        assert!(
            markers
                .markers
                .iter()
                .all(|m| m.status == MarkerStatus::Used),
            "{:?}",
            markers.markers
        );
        assert!(
            error.rms <= 0.005 && error.max <= 0.015,
            "{lens:?}: {}",
            error.describe()
        );
    }
}

#[test]
fn every_tag_seen_whole_is_found_with_its_id() {
    // Tags every 4.3 m (nearly every frame sees one) and every 20 m (the two-pass search
    // passes over the frames between them).
    for (length_m, spacing_m) in [(30.0, 4.3), (70.0, 20.0)] {
        let longer;
        let dir = if spacing_m < 10.0 {
            pinhole_survey()
        } else {
            longer = simulated_with(SimLens::Pinhole, length_m, spacing_m);
            longer.path()
        };
        let survey = Survey::load(dir).unwrap();
        let search = detect_in_survey(&survey, &|_, _| {}, &AtomicBool::new(false));
        let (sightings, searched) = (search.sightings, search.frames_searched);
        let reference = survey
            .frames
            .iter()
            .filter(|f| f.role == timtam_core::Role::Reference)
            .count();
        println!("markers every {spacing_m} m: {searched} of {reference} frames searched");
        assert!(searched <= reference);
        if spacing_m > 10.0 {
            assert!(
                (searched as f64) < 0.8 * reference as f64,
                "{searched} of {reference} frames searched"
            );
        }
        every_tag_found(&survey, &sightings);
    }
}

/// Every tag whole in view in a reference frame (by the ground truth) is found there,
/// 97 % of them at least, and every detection is a painted tag where it is painted.
fn every_tag_found(survey: &Survey, sightings: &[timtam_core::markers::Sighting]) {
    let (mut expected, mut found) = (0, 0);
    for (i, frame) in survey.frames.iter().enumerate() {
        if frame.role != timtam_core::Role::Reference {
            continue;
        }
        let camera = survey.camera(frame);
        let gt = frame.gt.unwrap();
        let k = &camera.intrinsics;
        for marker in survey
            .markers
            .iter()
            .filter(|m| m.on_level(frame.level.as_deref()))
        {
            // Whole: the black square and its quiet zone well inside the image.
            let quiet = timtam_core::survey::Marker {
                size_m: marker.size_m * 10.0 / 8.0,
                ..marker.clone()
            };
            let inside = quiet.corners_in_world().iter().all(|w| {
                camera.world_to_pixel(&gt, *w).is_some_and(|p| {
                    p[0] > 4.0
                        && p[1] > 4.0
                        && p[0] < k.width as f64 - 5.0
                        && p[1] < k.height as f64 - 5.0
                })
            });
            let seen = sightings
                .iter()
                .any(|s| s.frame == i && s.detection.id == marker.marker_id);
            if inside {
                expected += 1;
                found += usize::from(seen);
            }
        }
        // No false ids: every detection is a surveyed tag that is in view there.
        for s in sightings.iter().filter(|s| s.frame == i) {
            let marker = survey
                .markers
                .iter()
                .find(|m| m.marker_id == s.detection.id)
                .unwrap_or_else(|| {
                    panic!("{}: id {} is not painted", frame.frame_id, s.detection.id)
                });
            let centre = camera
                .world_to_pixel(
                    &gt,
                    [marker.world_from_marker.x, marker.world_from_marker.y],
                )
                .unwrap();
            let c = &s.detection.corners_px;
            let detected = [(c[0][0] + c[2][0]) / 2.0, (c[0][1] + c[2][1]) / 2.0];
            assert!(
                (centre[0] - detected[0]).hypot(centre[1] - detected[1]) < 4.0,
                "{}: tag {} detected at {detected:?}, painted at {centre:?}",
                frame.frame_id,
                s.detection.id
            );
        }
    }
    println!("{found} of {expected} tags seen whole were found");
    assert!(expected > 40, "{expected} tags in view");
    assert!(
        found as f64 >= 0.97 * expected as f64,
        "{found} of {expected}"
    );
}

#[test]
fn a_moved_marker_is_left_out() {
    // The third surveyed marker's pose 0.3 m off in x (as if knocked and refixed).
    let mut survey = Survey::load(pinhole_survey()).unwrap();
    let marker = &mut survey.data.markers[2];
    let moved = marker.marker_id;
    marker.world_from_marker.x += 0.3;
    // Without the frames' registration: the markers' checks are what is tested.
    let poses = poses(&survey, &timtam_tests::params_without_registration());
    let markers = poses.markers.as_ref().unwrap();
    for m in &markers.markers {
        if m.marker_id == moved {
            assert!(
                matches!(m.status, MarkerStatus::Inconsistent { offset_m, .. } if (0.2..0.4).contains(&offset_m)),
                "{m:?}"
            );
        } else {
            assert_eq!(m.status, MarkerStatus::Used, "{m:?}");
        }
    }
    assert!(
        poses
            .warnings
            .iter()
            .any(|w| w.to_string().contains(&format!("marker {moved}"))
                && w.to_string().contains("left out"))
    );
    let error = reference_pose_error(&survey, &poses).unwrap();
    eprintln!("a marker moved 0.3 m left out: {}", error.describe());
    assert!(error.rms <= 0.005, "{}", error.describe());
}

/// Runs `code` with Python; `None` where OpenCV or the AprilTag bindings are missing
/// (outside CI).
fn python(code: &str, args: &[&Path]) -> Option<String> {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(code)
        .args(args)
        .output();
    let missing = match &out {
        Ok(o) if o.status.success() => return Some(String::from_utf8_lossy(&o.stdout).to_string()),
        Ok(o) => {
            let stderr = String::from_utf8_lossy(&o.stderr).to_string();
            assert!(
                stderr.contains("No module named"),
                "python failed: {stderr}"
            );
            stderr
        }
        Err(e) => format!("python3 cannot be started: {e}"),
    };
    assert!(
        std::env::var("CI").map_or(true, |v| v != "true"),
        "pupil-apriltags or OpenCV is not installed: CI must check the tag convention with them ({missing})"
    );
    eprintln!("skipped: {missing}");
    None
}

#[test]
fn corners_agree_with_the_apriltag_library_and_opencv() {
    let survey = Survey::load(pinhole_survey()).unwrap();
    let sightings = detect_in_survey(&survey, &|_, _| {}, &AtomicBool::new(false)).sightings;
    // A few frames, each with a tag near the middle of the image.
    let picks: Vec<_> = sightings
        .iter()
        .filter(|s| {
            let c = s.detection.corners_px[0];
            (c[0] - 320.0).abs() < 200.0 && (c[1] - 240.0).abs() < 150.0
        })
        .take(6)
        .collect();
    assert!(picks.len() >= 4);
    let code = r#"
import sys, numpy as np, cv2, pupil_apriltags
from PIL import Image
apriltag = pupil_apriltags.Detector(families='tag36h11')
opencv = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
for path in sys.argv[1:]:
    im = np.array(Image.open(path).convert('L'))
    for d in apriltag.detect(im):
        print(path, 'apriltag', d.tag_id, ' '.join('%.3f %.3f' % (x, y) for x, y in d.corners))
    corners, ids, _ = opencv.detectMarkers(im)
    for c, i in zip(corners, [] if ids is None else ids.ravel()):
        print(path, 'opencv', i, ' '.join('%.3f %.3f' % (x, y) for x, y in c.reshape(4, 2)))
"#;
    let paths: Vec<std::path::PathBuf> = picks
        .iter()
        .map(|s| survey.image_path(&survey.frames[s.frame]))
        .collect();
    let args: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
    let Some(out) = python(code, &args) else {
        return;
    };
    let mut checked = [0, 0];
    for (s, path) in picks.iter().zip(&paths) {
        for line in out.lines() {
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts[0] != path.display().to_string()
                || parts[2].parse::<u32>().ok() != Some(s.detection.id)
            {
                continue;
            }
            let theirs: Vec<[f64; 2]> = parts[3..]
                .chunks(2)
                .map(|p| [p[0].parse().unwrap(), p[1].parse().unwrap()])
                .collect();
            // The AprilTag library lists bottom-left, bottom-right, top-right,
            // top-left, with a pixel's centre at +0.5; OpenCV lists its own top-left
            // first, which is the tag's bottom-right (its image is turned by 180°).
            // OpenCV refines no corner by default: its corners are whole pixels.
            let (order, offset, k, tolerance) = match parts[1] {
                "apriltag" => ([3, 2, 1, 0], 0.5, 0, 0.5),
                _ => ([2, 3, 0, 1], 0.0, 1, 1.6),
            };
            for (mine, &j) in s.detection.corners_px.iter().zip(&order) {
                let t = [theirs[j][0] - offset, theirs[j][1] - offset];
                let d = (mine[0] - t[0]).hypot(mine[1] - t[1]);
                assert!(
                    d < tolerance,
                    "{} {line}: corner {mine:?} vs {t:?}",
                    parts[1]
                );
            }
            checked[k] += 1;
        }
    }
    assert!(checked[0] >= 4 && checked[1] >= 4, "checked {checked:?}");
}
