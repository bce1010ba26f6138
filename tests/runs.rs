//! Maps from several runs on rendered simulations: a later run with no anchors is
//! registered to the first run's map, extends it where the drift advanced, and the
//! re-sprayed patch of the back is found as the one change; its query frames localise
//! in the merged map. A run of another mine is refused and leaves the map as it was;
//! runs given in another order give the same map.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::map::MapManifest;
use timtam_core::params::Params;
use timtam_core::runs::{RunInput, build_runs_map};
use timtam_core::simulate::later::{EXTENSION_M, changed_patch};
use timtam_core::simulate::{SimConfig, read_truth, simulate};

const LENGTH_M: f64 = 30.0;

fn simulated(seed: u64, day: u32) -> (tempfile::TempDir, Survey) {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed,
        day,
        length_m: LENGTH_M,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    (dir, survey)
}

fn build(
    surveys: &[&Survey],
    params: &Params,
    out: &std::path::Path,
) -> timtam_core::runs::RunsReport {
    let inputs: Vec<RunInput> = surveys.iter().map(|s| RunInput::of(s)).collect();
    build_runs_map(&inputs, params, out, &mut |_| {}, &AtomicBool::new(false)).expect("builds")
}

/// Intersection over union of two boxes `[x_min, y_min, x_max, y_max]`.
fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: [f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

#[test]
fn a_later_run_registers_extends_the_map_and_its_change_is_found() {
    let (_d1, day1) = simulated(3, 1);
    let (d2, day2) = simulated(3, 2);
    let out = tempfile::tempdir().unwrap();
    let report = build(&[&day1, &day2], &Params::default(), out.path());

    // The later run is registered: automatic anchors only, its poses near the truth
    // (on this procedural ceiling with 3 cm of relief, 10.3 mm RMS: the relief's
    // bias, which the plane model keeps).
    let run = &report.runs[1];
    assert!(run.registered && run.placed, "{}", run.message);
    assert_eq!((run.anchors.manual, run.anchors.marker), (0, 0));
    assert!(run.anchors.automatic >= 20, "{:?}", run.anchors);
    let poses = run.poses.as_ref().unwrap();
    let error = timtam_core::pipeline::reference_pose_error(&day2, poses).unwrap();
    println!("day 2 reference poses: {}", error.describe());
    assert!(error.rms < 0.012 && error.max < 0.03, "{error:?}");
    let registration = run.registration.as_ref().unwrap();
    println!(
        "registration: {} of {} frames confident, {:.1} frames/s",
        registration.confident, registration.tried, registration.frames_per_s
    );
    // The confident fits are aligned again on the map by the registration's direct
    // engine, and day 2 lies on the day-1 map beside it: the error of each day-2 frame
    // against the truth less that of the nearest day-1 frame.
    let anchors: Vec<_> = registration.frames.iter().filter(|f| f.anchor).collect();
    let aligned = anchors.iter().filter(|f| f.aligned).count();
    assert!(
        aligned * 10 >= anchors.len() * 9,
        "{aligned} of {}",
        anchors.len()
    );
    assert!(
        anchors
            .iter()
            .filter(|f| f.aligned)
            .all(|f| f.sigma[0] < timtam_core::runs::register::AUTOMATIC_SIGMA[0])
    );
    let day1_poses = report.runs[0].poses.as_ref().unwrap();
    let day1_errors: Vec<([f64; 2], [f64; 2])> = day1
        .frames
        .iter()
        .zip(&day1_poses.world_from_vehicle)
        .filter_map(|(f, p)| {
            let (g, p) = (f.gt?, (*p)?);
            Some(([g.x, g.y], [p.x - g.x, p.y - g.y]))
        })
        .collect();
    let mut relative = Vec::new();
    for (f, p) in day2.frames.iter().zip(&poses.world_from_vehicle) {
        let (Some(g), Some(p)) = (f.gt, p) else {
            continue;
        };
        let Some((at, e1)) = day1_errors.iter().min_by(|a, b| {
            (a.0[0] - g.x)
                .hypot(a.0[1] - g.y)
                .total_cmp(&(b.0[0] - g.x).hypot(b.0[1] - g.y))
        }) else {
            continue;
        };
        if (at[0] - g.x).hypot(at[1] - g.y) < 0.5 {
            relative.push((p.x - g.x - e1[0]).hypot(p.y - g.y - e1[1]));
        }
    }
    let rms = (relative.iter().map(|e| e * e).sum::<f64>() / relative.len() as f64).sqrt();
    println!(
        "day 2 against the day-1 map beside it: {:.2} mm RMS over {} frames",
        rms * 1e3,
        relative.len()
    );
    assert!(relative.len() >= 10 && rms < 0.002, "{rms}");

    // The extension: the upper level now reaches the advanced face.
    let manifest: MapManifest =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("map.json")).unwrap())
            .unwrap();
    let upper = manifest
        .levels
        .iter()
        .find(|l| l.level.as_deref() == Some("L1"))
        .unwrap();
    let x_max = upper.x_min + upper.width as f64 * upper.resolution_m;
    assert!(
        x_max > LENGTH_M + EXTENSION_M - 1.0,
        "the map ends at x = {x_max}"
    );
    assert!(run.new_area_m2 > 20.0, "{}", run.new_area_m2);

    // One change, where the back was re-sprayed, and nothing else.
    let truth = read_truth(d2.path()).unwrap();
    let patch = truth.changed_patch.unwrap();
    assert_eq!(patch, changed_patch(LENGTH_M));
    assert_eq!(report.changes.len(), 1, "{:?}", report.changes);
    let change = &report.changes[0];
    let found = [change.x_min, change.y_min, change.x_max, change.y_max];
    println!(
        "change found {found:?} ({:.2} m²), truth {patch:?}",
        change.area_m2
    );
    assert!(iou(found, patch) >= 0.5, "{found:?} against {patch:?}");
    assert_eq!((change.level.as_deref(), change.run), (Some("L1"), 1));

    // map.json: runs and changes, and the change layer with its world file.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("map.json")).unwrap())
            .unwrap();
    assert_eq!(json["runs"][1]["registered"], true);
    assert_eq!(json["runs"][0]["registered"], false);
    assert_eq!(
        json["runs"][1]["anchors"]["automatic"],
        run.anchors.automatic
    );
    assert_eq!(json["changes"][0]["level"], "L1");
    let change_png = out.path().join(upper.layers.change.as_ref().unwrap());
    assert!(change_png.with_extension("pgw").exists());
    let layer = image::open(&change_png).unwrap().to_luma8();
    let at = |x: f64, y: f64| {
        let c = ((x - upper.x_min) / upper.resolution_m) as u32;
        let r = ((upper.y_max - y) / upper.resolution_m) as u32;
        layer.get_pixel(c, r).0[0]
    };
    assert_eq!(
        at(0.5 * (patch[0] + patch[2]), 0.5 * (patch[1] + patch[3])),
        255
    );
    assert_eq!(at(0.4 * LENGTH_M, 0.0), 0);
    let poses_csv = std::fs::read_to_string(out.path().join("reference_poses.csv")).unwrap();
    assert!(poses_csv.starts_with("frame_id,x,y,theta,run\n"));
    assert!(
        poses_csv
            .lines()
            .any(|l| l.starts_with("d2r00000,") && l.ends_with(",1"))
    );

    // The later run's queries localise in the merged map, over the change and the
    // extension too.
    let map = timtam_core::map::Map::load(out.path()).unwrap();
    let refine_map = timtam_core::refine::RefineMap::from_map(&map).unwrap();
    let (results, _) = timtam_core::pipeline::refine_queries(
        &day2,
        &refine_map,
        &Params::default(),
        &timtam_core::pipeline::CoarseSource::Survey(
            &Default::default(),
            timtam_core::pipeline::WindowKind::Sigma,
        ),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let summary = timtam_core::pipeline::evaluate_results(&results);
    println!(
        "day 2 queries: {} of {} applied, {} harmful, median {:.1} mm",
        summary.applied,
        summary.queries,
        summary.harmful,
        summary.final_error_m.as_ref().unwrap().median * 1e3
    );
    assert!(summary.queries >= 10);
    assert_eq!(summary.harmful, 0);
    assert!(summary.applied as f64 >= 0.9 * summary.queries as f64);
    assert!(summary.final_error_m.as_ref().unwrap().median <= 0.01);
    let over = |from: f64, to: f64| {
        results
            .iter()
            .any(|r| r.applied && r.gt.is_some_and(|g| g.x >= from && g.x <= to))
    };
    assert!(
        over(patch[0] - 0.5, patch[2] + 0.5),
        "a query over the change is applied"
    );
    // Beyond the first run's map, which ends a metre past the old face.
    assert!(
        over(LENGTH_M + 1.5, LENGTH_M + EXTENSION_M),
        "a query over the extension is applied"
    );

    // Given the other way round, the anchored run is still placed first: the same map.
    let reversed = tempfile::tempdir().unwrap();
    let again = build(&[&day2, &day1], &Params::default(), reversed.path());
    assert_eq!(again.changes.len(), 1);
    assert!(again.runs[0].registered && !again.runs[1].registered);
    for layer in ["L1/mosaic.png", "L1/change.png", "L2/mosaic.png"] {
        assert_eq!(
            std::fs::read(out.path().join(layer)).unwrap(),
            std::fs::read(reversed.path().join(layer)).unwrap(),
            "{layer}"
        );
    }
}

#[test]
fn a_run_of_another_mine_is_refused_and_the_map_is_unchanged() {
    let (_d1, day1) = simulated(4, 1);
    // Another seed: the same galleries, another ceiling.
    let (_other, other) = simulated(40, 2);
    // The later run's registration to the map refuses it; the frames' registration
    // within each run is not what is tested.
    let params = timtam_tests::params_without_registration();
    let alone = tempfile::tempdir().unwrap();
    build(&[&day1], &params, alone.path());
    let both = tempfile::tempdir().unwrap();
    let report = build(&[&day1, &other], &params, both.path());
    let run = &report.runs[1];
    assert!(!run.registered && !run.placed);
    assert!(
        run.message.contains("not registered") && run.message.contains("same mine"),
        "{}",
        run.message
    );
    assert!(report.changes.is_empty());
    for layer in ["L1/mosaic.png", "L1/weight.png", "L2/mosaic.png"] {
        assert_eq!(
            std::fs::read(alone.path().join(layer)).unwrap(),
            std::fs::read(both.path().join(layer)).unwrap(),
            "{layer}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(both.path().join("map.json")).unwrap())
            .unwrap();
    assert_eq!(json["runs"][1]["placed"], false);
    assert_eq!(json["runs"][1]["frames_used"], 0);
    // A later run is registered with the queries' gate: outside the shipped model's
    // ground (another score) it is not registered, and the parameter is named.
    let mut zncc = params.clone();
    zncc.refine.score = timtam_core::params::ScoreKind::Zncc;
    let refused = tempfile::tempdir().unwrap();
    let report = build(&[&day1, &other], &zncc, refused.path());
    let run = &report.runs[1];
    assert!(!run.registered, "{}", run.message);
    assert!(run.message.contains("`refine.score`"), "{}", run.message);
}
