//! `simulate` is deterministic per seed, writes a log that loads with no warnings, and
//! its data has the properties the rest of timtam relies on.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use timtam_core::simulate::{SimConfig, simulate};
use timtam_core::survey::ImageCheck;
use timtam_core::{Role, Survey};

/// The shortest mine, with half the default frames: what these tests check holds
/// frame by frame.
fn small(seed: u64) -> SimConfig {
    SimConfig {
        seed,
        length_m: 20.0,
        reference_spacing_m: 1.0,
        query_spacing_m: 4.0,
        ..SimConfig::default()
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_data() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    simulate(&small(3), a.path()).expect("simulates");
    simulate(&small(3), b.path()).expect("simulates");
    simulate(&small(4), c.path()).expect("simulates");
    let (ta, tb, tc) = (
        timtam_tests::tree_bytes(a.path()),
        timtam_tests::tree_bytes(b.path()),
        timtam_tests::tree_bytes(c.path()),
    );
    assert_eq!(ta.len(), tb.len());
    for ((na, ba), (nb, bb)) in ta.iter().zip(&tb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between two runs with the same seed");
    }
    let frames = |t: &Vec<(String, Vec<u8>)>| {
        t.iter()
            .find(|(n, _)| n == "frames.csv")
            .map(|(_, b)| b.clone())
    };
    assert_ne!(frames(&ta), frames(&tc), "another seed gives other poses");
    let image = |t: &Vec<(String, Vec<u8>)>| {
        t.iter()
            .find(|(n, _)| n.ends_with("r00010.png"))
            .map(|(_, b)| b.clone())
    };
    assert_ne!(image(&ta), image(&tc), "another seed gives other pixels");

    let survey = Survey::load(a.path()).expect("loads");
    assert!(survey.warnings.is_empty(), "{:?}", survey.warnings);
    assert!(survey.skipped.is_empty());
}

#[test]
fn simulated_truths_are_consistent() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulate(&small(5), dir.path()).expect("simulates");
    // Coarse errors follow the configured sigmas; ground truth exists for every frame.
    let queries: Vec<_> = data
        .frames
        .iter()
        .filter(|f| f.role == Role::Query)
        .collect();
    assert!(queries.len() >= 8);
    for q in &queries {
        let (c, g) = (q.coarse.expect("coarse"), q.gt.expect("gt"));
        assert!(
            c.distance(&g) < 3.0,
            "coarse error stays within a few sigmas"
        );
    }
    // Odometry drifts: its frame is not the world frame.
    let last = data
        .frames
        .iter()
        .rfind(|f| f.role == Role::Reference)
        .expect("refs");
    assert!(last.odom.expect("odom").distance(&last.gt.expect("gt")) > 0.5);
    // Both levels have reference and query frames.
    for level in ["L1", "L2"] {
        for role in [Role::Reference, Role::Query] {
            assert!(
                data.frames
                    .iter()
                    .any(|f| f.role == role && f.level.as_deref() == Some(level)),
                "{level} {role:?}"
            );
        }
    }
    // Wi-Fi: unknown BSSIDs are heard and some scans hear no known AP.
    let known: Vec<&str> = data
        .access_points
        .iter()
        .map(|a| a.bssid.as_str())
        .collect();
    let only_unknown = data
        .scans
        .iter()
        .filter(|s| {
            s.readings
                .iter()
                .all(|r| !known.contains(&r.bssid.as_str()))
        })
        .count();
    assert!(only_unknown > 0, "a stretch with no known AP");
    assert!(
        data.access_points
            .iter()
            .all(|a| (a.normal[0].hypot(a.normal[1]) - 1.0).abs() < 1e-9)
    );
    assert!(timtam_core::simulate::read_truth(dir.path()).is_some());
}

#[test]
fn frames_look_like_a_dim_unevenly_lit_ceiling() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulate(&small(6), dir.path()).expect("simulates");
    let frame = data
        .frames
        .iter()
        .find(|f| f.role == Role::Reference)
        .expect("a frame");
    let img = timtam_core::imageio::load_gray(&dir.path().join(&frame.image)).expect("decodes");
    let mean = img.data.iter().map(|&v| v as f32 / 256.0).sum::<f32>() / img.data.len() as f32;
    assert!((25.0..110.0).contains(&mean), "dim: mean {mean}");
    let (w, h) = (img.width as usize, img.height as usize);
    let region = |x0: usize, y0: usize| {
        let mut s = 0.0;
        for y in y0..y0 + 40 {
            for x in x0..x0 + 40 {
                s += img.data[y * w + x] as f32 / 256.0;
            }
        }
        s / 1600.0
    };
    let centre = region(w / 2 - 20, h / 2 - 60);
    let corner = region(0, 0);
    assert!(
        centre > 1.5 * corner,
        "vignetting and lamp falloff: centre {centre}, corner {corner}"
    );
}

#[test]
fn bad_configuration_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let e = simulate(
        &SimConfig {
            length_m: 5.0,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .expect_err("too short");
    assert!(e.to_string().contains("length must be between"));
    std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
    let e = simulate(&small(1), dir.path()).expect_err("non-empty folder");
    assert!(
        e.to_string().contains("is not empty and holds no survey"),
        "{e}"
    );
    assert!(
        dir.path().join("notes.txt").exists(),
        "nothing of the user's is touched"
    );
}

#[test]
fn anchors_without_noise_sit_on_the_truth_and_the_defaults_keep_theirs() {
    let tables = |config: &SimConfig| {
        let dir = tempfile::tempdir().unwrap();
        simulate(
            &SimConfig {
                render_images: false,
                ..config.clone()
            },
            dir.path(),
        )
        .expect("simulates");
        let survey = Survey::load_with(dir.path(), ImageCheck::None).expect("loads");
        survey
            .all_anchors()
            .iter()
            .map(|a| {
                let frame = survey
                    .frames
                    .iter()
                    .find(|f| f.frame_id == a.frame_id)
                    .unwrap();
                let gt = frame.gt.unwrap();
                let heading = a.pose.theta.map(|t| (t - gt.theta).abs());
                ((a.pose.x - gt.x).hypot(a.pose.y - gt.y), heading)
            })
            .collect::<Vec<_>>()
    };
    let exact = tables(&SimConfig {
        anchor_sigma_m: 0.0,
        ..small(3)
    });
    let noisy = tables(&small(3));
    assert!(exact.len() >= 3 && exact.len() == noisy.len());
    // Positions rounded to 0.1 mm, headings to 1e-5 rad.
    for (d, h) in &exact {
        assert!(*d < 1e-4 && h.is_none_or(|h| h < 1e-5), "{d} {h:?}");
    }
    let worst = noisy.iter().map(|(d, _)| *d).fold(0.0, f64::max);
    assert!(worst > 1e-3 && worst < 0.02, "{worst}");
}
