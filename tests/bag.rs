//! ROS 2 bags written by independent writers (the Python `rosbags` package's rosbag2
//! writer, MCAP and sqlite3, and the `mcap` package's zstd-chunked writer, through
//! `scripts/survey_to_bag.py`) from the bundled sample, imported and compared with the
//! sample: camera, mount, frames, odometry, ground truth, images and the map built.
//! Then the bad bags: cut short, unknown encoding, no CameraInfo, an odometry gap,
//! stamps out of order, a camera that does not look up, an unsupported lens model.
//! Without those packages the tests say so and pass, except under CI (`CI=true`), where
//! `.ci/run` installs it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::bag::{Bag, BagError, ImportOptions, ImportReport, import_bag};
use timtam_core::survey::{ImageCheck, Role};

/// Writes a bag from the sample with the given script flags; `None` (after saying why)
/// where `rosbags` is missing outside CI.
fn write_bag(dir: &Path, name: &str, flags: &[&str]) -> Option<PathBuf> {
    write_bag_of(&timtam_tests::sample_survey(), dir, name, flags)
}

fn write_bag_of(survey: &Path, dir: &Path, name: &str, flags: &[&str]) -> Option<PathBuf> {
    let out = dir.join(name);
    let script = timtam_tests::repo_root().join("scripts/survey_to_bag.py");
    let result = std::process::Command::new("python3")
        .arg(&script)
        .arg(survey)
        .arg(&out)
        .args(flags)
        .output();
    let missing = match &result {
        Ok(o) if o.status.success() => return Some(out),
        Ok(o) => {
            let stderr = String::from_utf8_lossy(&o.stderr).to_string();
            assert!(
                stderr.contains("No module named"),
                "survey_to_bag.py {flags:?} failed: {stderr}"
            );
            stderr
        }
        Err(e) => format!("python3 cannot be started: {e}"),
    };
    assert!(
        std::env::var("CI").map_or(true, |v| v != "true"),
        "the Python rosbags or mcap package is not installed: CI must check bags written by them ({missing})"
    );
    eprintln!("skipped: rosbags or mcap is not installed ({missing})");
    None
}

fn import(bag: &Path, out: &Path, options: &ImportOptions) -> Result<ImportReport, BagError> {
    let bag = Bag::open(bag)?;
    import_bag(&bag, options, out, &mut |_| {}, &AtomicBool::new(false))
}

fn options() -> ImportOptions {
    ImportOptions {
        ceiling_distance_m: 2.5,
        keyframe_m: 0.05,
        gt_topic: Some("/ground_truth".into()),
        ..Default::default()
    }
}

fn sample_references(sample: &Survey) -> Vec<&timtam_core::Frame> {
    let mut refs: Vec<_> = sample
        .data
        .frames
        .iter()
        .filter(|f| f.role == Role::Reference)
        .collect();
    refs.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    refs
}

const BAG_START_S: f64 = 1_700_000_000.0;

/// The imported survey matches the sample's reference frames one to one by stamp.
fn assert_matches_sample(imported: &Survey, sample: &Survey) {
    let (cam, original) = (
        &imported.data.manifest.cameras[0],
        &sample.data.manifest.cameras[0],
    );
    assert_eq!(
        cam.intrinsics, original.intrinsics,
        "intrinsics and distortion exact"
    );
    assert_eq!(cam.vehicle_from_camera, original.vehicle_from_camera);
    assert_eq!(cam.ceiling_distance_m, original.ceiling_distance_m);
    let refs = sample_references(sample);
    assert_eq!(imported.data.frames.len(), refs.len());
    for (f, o) in imported.data.frames.iter().zip(&refs) {
        assert!(
            (f.time_s - BAG_START_S - o.time_s).abs() < 1e-6,
            "{} vs {}",
            f.time_s,
            o.time_s
        );
        let (a, b) = (f.odom.unwrap(), o.odom.unwrap());
        assert!(
            (a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12,
            "{a:?} {b:?}"
        );
        assert!((a.theta - b.theta).abs() < 1e-12, "{a:?} {b:?}");
        let (a, b) = (f.gt.unwrap(), o.gt.unwrap());
        assert!((a.x - b.x).abs() < 1e-12 && (a.theta - b.theta).abs() < 1e-12);
        assert_eq!(f.role, Role::Reference);
    }
}

/// The imported survey with the sample's frame ids, levels and anchors (`anchors.csv`
/// and surveyed frames: a bag carries
/// none of them), so that both build the same map.
fn with_sample_ids(imported: &Path, sample: &Survey) {
    let mut survey = Survey::load(imported).unwrap();
    let refs = sample_references(sample);
    for (f, o) in survey.data.frames.iter_mut().zip(&refs) {
        f.frame_id = o.frame_id.clone();
        f.level = o.level.clone();
        f.surveyed = o.surveyed;
    }
    survey.data.anchors = sample.data.anchors.clone();
    survey.data.write(imported).unwrap();
}

fn map_layers(survey: &Survey, out: &Path) -> Vec<(String, Vec<u8>)> {
    let params = timtam_tests::params_without_registration();
    timtam_core::pipeline::build_map(survey, &params, out, &mut |_| {}, &AtomicBool::new(false))
        .unwrap();
    timtam_tests::tree_bytes(out)
        .into_iter()
        .filter(|(name, _)| name.ends_with(".png") || name.ends_with(".pgw"))
        .collect()
}

#[test]
fn a_compressed_mcap_bag_imports_to_the_sample_and_builds_the_same_map() {
    let dir = tempfile::tempdir().unwrap();
    // Each image published three times 1/30 s apart while the vehicle stands still.
    let Some(bag) = write_bag(
        dir.path(),
        "sample_mcap",
        &["--images", "compressed", "--repeat", "3"],
    ) else {
        return;
    };
    let out = dir.path().join("imported");
    let report = import(&bag, &out, &options()).unwrap();
    let sample = Survey::load(&timtam_tests::sample_survey()).unwrap();
    let refs = sample_references(&sample);
    assert_eq!(report.images_seen as usize, 3 * refs.len());
    assert_eq!(report.within_keyframe_spacing as usize, 2 * refs.len());
    assert_eq!(report.frames, refs.len());
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    let imported = Survey::load_with(&out, ImageCheck::Headers).unwrap();
    assert!(imported.skipped.is_empty());
    assert_matches_sample(&imported, &sample);
    // The compressed bytes are kept as they are.
    for (f, o) in imported.data.frames.iter().zip(&refs) {
        let a = std::fs::read(out.join(&f.image)).unwrap();
        let b = std::fs::read(sample.root.join(&o.image)).unwrap();
        assert!(a == b, "{} differs from {}", f.image, o.image);
    }
    // The same images, odometry and anchors: the same map, byte for byte.
    let b = map_layers(&sample, &dir.path().join("map_sample"));
    assert!(b.len() >= 6, "{} layer files", b.len());
    with_sample_ids(&out, &sample);
    let a = map_layers(
        &Survey::load(&out).unwrap(),
        &dir.path().join("map_imported"),
    );
    assert_eq!(a.len(), b.len());
    for ((na, da), (nb, db)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(da == db, "{na} differs");
    }

    // A time range: seconds after the first image.
    let ranged = dir.path().join("ranged");
    let options = ImportOptions {
        start_s: Some(10.0),
        end_s: Some(20.0),
        ..options()
    };
    let report = import(&bag, &ranged, &options).unwrap();
    let first = refs[0].time_s;
    let expected = refs
        .iter()
        .filter(|f| (10.0..=20.0).contains(&(f.time_s - first)))
        .count();
    assert_eq!(report.frames, expected);
    assert!(report.outside_time_range > 0);
}

/// The sample with its JPEGs decoded once and stored as PNG: the pixels a raw-image bag
/// carries, whichever decoder wrote it.
fn png_sample(dir: &Path) -> PathBuf {
    let root = dir.join("png-sample");
    let mut survey = Survey::load(&timtam_tests::sample_survey()).unwrap();
    std::fs::create_dir_all(root.join("images")).unwrap();
    for f in &mut survey.data.frames {
        let gray = timtam_core::imageio::load_gray(&survey.root.join(&f.image)).unwrap();
        let pixels: Vec<u8> = gray.data.iter().map(|v| (v >> 8) as u8).collect();
        f.image = format!("images/{}.png", f.frame_id);
        timtam_core::imageio::save_png_u8(&root.join(&f.image), gray.width, gray.height, &pixels)
            .unwrap();
    }
    survey.data.write(&root).unwrap();
    root
}

#[test]
fn raw_images_in_sqlite3_and_every_raw_encoding_keep_their_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let sample = Survey::load(&png_sample(dir.path())).unwrap();
    let refs = sample_references(&sample);
    for (storage, encoding) in [
        ("sqlite3", "mono8"),
        ("mcap-zstd", "mono8"),
        ("mcap", "mono16"),
        ("mcap", "rgb8"),
        ("sqlite3", "bgra8"),
    ] {
        let mut name = format!("{storage}_{encoding}");
        if storage == "mcap-zstd" {
            name.push_str(".mcap");
        }
        let flags = [
            "--storage",
            storage,
            "--images",
            "raw",
            "--encoding",
            encoding,
        ];
        let Some(bag) = write_bag_of(&sample.root, dir.path(), &name, &flags) else {
            return;
        };
        let out = dir.path().join(format!("imported_{name}"));
        let report = import(&bag, &out, &options()).unwrap();
        assert!(report.problems.is_empty(), "{name}: {:?}", report.problems);
        let imported = Survey::load_with(&out, ImageCheck::Headers).unwrap();
        assert_matches_sample(&imported, &sample);
        for (f, o) in imported.data.frames.iter().zip(&refs).step_by(10) {
            let a = timtam_core::imageio::load_gray(&out.join(&f.image)).unwrap();
            let b = timtam_core::imageio::load_gray(&sample.root.join(&o.image)).unwrap();
            assert_eq!((a.width, a.height), (b.width, b.height));
            // 8-bit sources load as v << 8, mono16 was written as v * 257.
            let same = a.data.iter().zip(&b.data).all(|(x, y)| x >> 8 == y >> 8);
            assert!(
                same,
                "{name}: {} has other pixels than {}",
                f.image, o.image
            );
        }
    }
}

#[test]
fn a_bag_cut_short_imports_what_it_holds_and_says_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let Some(bag) = write_bag(dir.path(), "killed", &["--images", "compressed"]) else {
        return;
    };
    // The recording killed: the file stops mid-way and rosbag2 never wrote metadata.yaml.
    let file = bag.join("killed.mcap");
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() * 3 / 5]).unwrap();
    std::fs::remove_file(bag.join("metadata.yaml")).unwrap();
    let opened = Bag::open(&bag).unwrap();
    assert!(
        opened.warnings[0].contains("no metadata.yaml"),
        "{:?}",
        opened.warnings
    );
    let (topics, end) = opened.topics().unwrap();
    assert!(
        matches!(end, timtam_core::bag::ReadEnd::Truncated { .. }),
        "{end:?}"
    );
    assert!(
        topics
            .iter()
            .any(|t| t.name == "/camera/image/compressed" && t.count > 10)
    );
    let out = dir.path().join("imported");
    let report = import(&bag, &out, &options()).unwrap();
    let total = sample_references(&Survey::load(&timtam_tests::sample_survey()).unwrap()).len();
    assert!(
        report.frames > total / 3 && report.frames < total,
        "{}",
        report.frames
    );
    assert!(report.truncated.is_some());
    let cut = report
        .problems
        .iter()
        .find(|p| p.message.contains("cut short"))
        .unwrap();
    assert!(
        cut.message
            .contains("the last image read is stamped 17000000"),
        "{cut}"
    );
    assert!(
        Survey::load_with(&out, ImageCheck::Headers)
            .unwrap()
            .skipped
            .is_empty()
    );
}

#[test]
fn bad_bags_are_reported_with_topic_and_stamp_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let raw = ["--images", "raw", "--storage", "sqlite3"];
    let bag = |name: &str, extra: &[&str]| -> Option<PathBuf> {
        let flags: Vec<&str> = raw.iter().chain(extra).copied().collect();
        write_bag(dir.path(), name, &flags)
    };

    // An encoding timtam does not read: every image left out, each named.
    let Some(b) = bag("yuv", &["--encoding", "yuv422"]) else {
        return;
    };
    let err = import(&b, &out, &options()).unwrap_err().to_string();
    assert!(
        err.contains("yuv422") && err.contains("/camera/image_raw at 1700000000."),
        "{err}"
    );
    assert!(!out.exists(), "a failed import writes nothing");

    // No CameraInfo.
    let b = bag("no_info", &["--no-camera-info"]).unwrap();
    let err = import(&b, &out, &options()).unwrap_err().to_string();
    assert!(err.contains("sensor_msgs/msg/CameraInfo"), "{err}");

    // An unsupported lens model, named.
    let b = bag("rational", &["--distortion-model", "rational_polynomial"]).unwrap();
    let err = import(&b, &out, &options()).unwrap_err().to_string();
    assert!(
        err.contains("rational_polynomial") && err.contains("/camera/camera_info"),
        "{err}"
    );

    // A camera tilted 30 degrees forward does not look at the ceiling.
    let b = bag("tilted", &["--tilt-deg", "30"]).unwrap();
    let err = import(&b, &out, &options()).unwrap_err().to_string();
    assert!(
        err.contains("does not look up") && err.contains("30.0 degrees"),
        "{err}"
    );

    // Ten seconds without odometry: the images there are left out, each with its stamp.
    let b = bag("gap", &["--odom-gap", "10:20"]).unwrap();
    let report = import(&b, &out, &options()).unwrap();
    let gaps: Vec<_> = report
        .problems
        .iter()
        .filter(|p| p.message.contains("no odometry within"))
        .collect();
    assert!(gaps.len() >= 10, "{:?}", report.problems);
    assert!(
        gaps.iter()
            .all(|p| p.topic == "/camera/image_raw" && p.stamp.is_some())
    );
    assert_eq!(report.images_left_out as usize, gaps.len());
    assert_eq!(report.frames + gaps.len(), report.images_seen as usize);

    // Two images with their stamps swapped: the second is out of order.
    let b = bag("swapped", &["--swap-stamps", "5"]).unwrap();
    let report = import(&b, &out, &options()).unwrap();
    let late: Vec<_> = report
        .problems
        .iter()
        .filter(|p| p.message.contains("out of order"))
        .collect();
    assert_eq!(late.len(), 1, "{:?}", report.problems);
    assert_eq!(report.frames + 1, report.images_seen as usize);

    // A topic that is not there, and a file that is not a bag.
    let missing = ImportOptions {
        image_topic: Some("/nope".into()),
        ..options()
    };
    let err = import(&b, &out, &missing).unwrap_err().to_string();
    assert!(
        err.contains("--image-topic /nope") && err.contains("--list"),
        "{err}"
    );
    let not_a_bag = dir.path().join("notes.txt");
    std::fs::write(&not_a_bag, "hello").unwrap();
    assert!(
        Bag::open(&not_a_bag)
            .unwrap_err()
            .to_string()
            .contains("not an .mcap")
    );
    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, [0u8; 100]).unwrap();
    let err = import(&garbage, &out, &options()).unwrap_err().to_string();
    assert!(err.contains("image"), "{err}");
}

#[test]
fn a_cancelled_or_failed_import_leaves_the_previous_survey_as_it_was() {
    // Written by the core's own MCAP fixture writer: no Python needed.
    let dir = tempfile::tempdir().unwrap();
    let sample = Survey::load(&timtam_tests::sample_survey()).unwrap();
    let bag = dir.path().join("fixture.mcap");
    timtam_core::bag::fixture::write_mcap(&sample, Role::Reference, &bag).unwrap();
    let out = dir.path().join("survey");
    let report = import(&bag, &out, &options()).unwrap();
    assert_eq!(report.frames, sample_references(&sample).len());
    let before = timtam_tests::tree_bytes(&out);

    let opened = Bag::open(&bag).unwrap();
    let cancelled = import_bag(
        &opened,
        &options(),
        &out,
        &mut |_| {},
        &AtomicBool::new(true),
    );
    assert!(
        matches!(cancelled, Err(BagError::Cancelled)),
        "{cancelled:?}"
    );
    let wrong_topic = ImportOptions {
        odom_topic: Some("/camera/camera_info".into()),
        ..options()
    };
    let err = import(&bag, &out, &wrong_topic).unwrap_err().to_string();
    assert!(err.contains("not nav_msgs/msg/Odometry"), "{err}");
    assert_eq!(timtam_tests::tree_bytes(&out), before);
    let staging: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains("staging"))
        .collect();
    assert!(staging.is_empty(), "{staging:?}");
}
