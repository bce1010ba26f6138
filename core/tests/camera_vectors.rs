//! OpenCV's own projections of `tests/data/camera_vectors.json` (cv2.projectPoints and
//! cv2.fisheye.projectPoints) reproduced to 1e-6 px, and inverted back.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use serde_json::Value;
use timtam_core::{Intrinsics, Lens};

fn cases() -> Vec<Value> {
    let text = include_str!("data/camera_vectors.json");
    let v: Value = serde_json::from_str(text).expect("test data parses");
    v["cases"].as_array().expect("cases").clone()
}

fn intrinsics(case: &Value) -> Intrinsics {
    let f = |k: &str| case[k].as_f64().expect(k);
    let d: Vec<f64> = case["distortion"]
        .as_array()
        .expect("distortion")
        .iter()
        .map(|x| x.as_f64().expect("num"))
        .collect();
    let lens = match case["model"].as_str().expect("model") {
        "pinhole" => {
            let mut k = [0.0; 5];
            k[..d.len()].copy_from_slice(&d);
            Lens::Pinhole(k)
        }
        "fisheye" => {
            let mut k = [0.0; 4];
            k[..d.len()].copy_from_slice(&d);
            Lens::Fisheye(k)
        }
        m => panic!("unknown model {m}"),
    };
    Intrinsics::new(
        case["width"].as_u64().expect("w") as u32,
        case["height"].as_u64().expect("h") as u32,
        f("fx"),
        f("fy"),
        f("cx"),
        f("cy"),
        lens,
    )
}

#[test]
fn projections_match_opencv() {
    let mut checked = 0;
    for case in cases() {
        let k = intrinsics(&case);
        for p in case["points"].as_array().expect("points") {
            let n = [
                p["normalised"][0].as_f64().expect("x"),
                p["normalised"][1].as_f64().expect("y"),
            ];
            let expected = [
                p["pixel"][0].as_f64().expect("u"),
                p["pixel"][1].as_f64().expect("v"),
            ];
            let got = k
                .project(n)
                .unwrap_or_else(|| panic!("{} point {n:?} is imaged", case["model"]));
            let err = (got[0] - expected[0]).hypot(got[1] - expected[1]);
            assert!(
                err < 1e-6,
                "{}: {n:?} -> {got:?}, OpenCV {expected:?} (err {err:e})",
                case["model"]
            );
            let back = k.unproject(expected).expect("unprojects");
            assert!(
                (back[0] - n[0]).abs() < 1e-8 && (back[1] - n[1]).abs() < 1e-8,
                "{back:?} vs {n:?}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 41 + 16 + 15 + 41);
}

#[test]
fn round_trip_over_every_test_camera() {
    for case in cases() {
        let k = intrinsics(&case);
        let mut worst: f64 = 0.0;
        let mut imaged = 0usize;
        for v in (0..k.height).step_by(3) {
            for u in (0..k.width).step_by(3) {
                let pixel = [u as f64 + 0.5, v as f64 + 0.5];
                if let Some(n) = k.unproject(pixel) {
                    let back = k.project(n).expect("projects");
                    worst = worst.max((back[0] - pixel[0]).hypot(back[1] - pixel[1]));
                    imaged += 1;
                }
            }
        }
        let total = (k.width as usize).div_ceil(3) * (k.height as usize).div_ceil(3);
        assert!(
            worst < 1e-6,
            "{}: worst round trip {worst:e} px",
            case["model"]
        );
        // Only pixels beyond 90 degrees off-axis (the 1024x768 fisheye's corners, about
        // a sixth of its image) may lack a ray.
        assert!(
            imaged as f64 > 0.8 * total as f64,
            "{}: {imaged}/{total} pixels imaged",
            case["model"]
        );
    }
}
