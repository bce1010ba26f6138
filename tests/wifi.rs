//! Wi-Fi coarse localisation on the default simulation: the path-loss fit recovers the
//! simulator's model, scans localise on the pose graph, bad Wi-Fi input has defined
//! behaviour, and the two-stage pipeline (Wi-Fi coarse, mosaic refinement) succeeds.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::evaluate::SUCCESS_M;
use timtam_core::params::Params;
use timtam_core::pipeline::{CoarseSource, build_in_memory, refine_queries};
use timtam_core::refine::RefineMap;
use timtam_core::simulate::{SimConfig, simulate};
use timtam_core::survey::{ImageCheck, Survey};
use timtam_core::wifi::{
    WifiCoarseOptions, WifiScene, fit_path_loss, localise_survey, query_coarse_poses, report_json,
};

fn truth(dir: &std::path::Path) -> (f64, f64) {
    let sim: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("simulation.json")).unwrap())
            .unwrap();
    (
        sim["rssi_d0_dbm"].as_f64().unwrap(),
        sim["eta"].as_f64().unwrap(),
    )
}

#[test]
fn fit_and_localisation_on_the_default_simulation() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        &SimConfig {
            render_images: false,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .expect("simulates");
    let survey = Survey::load_with(dir.path(), ImageCheck::None).expect("loads");
    let (d0, eta) = truth(dir.path());

    let fit = fit_path_loss(&survey.access_points, &survey.scans).expect("fits");
    println!(
        "fit: rssi_d0 {:.2} dBm (truth {d0}), eta {:.3} (truth {eta}), sigma {:.2} dB, {} readings",
        fit.global.rssi_d0_dbm, fit.global.eta, fit.global.sigma_db, fit.global.readings
    );
    assert!(
        (fit.global.eta - eta).abs() <= 0.05 * eta,
        "eta {} vs {eta}",
        fit.global.eta
    );
    assert!(
        (fit.global.rssi_d0_dbm - d0).abs() <= 1.0,
        "rssi_d0 {} vs {d0}",
        fit.global.rssi_d0_dbm
    );
    assert!((fit.global.sigma_db - 4.0).abs() < 0.5);
    assert!(
        fit.unknown_readings > 0,
        "the simulator's unknown APs are left out"
    );

    for (label, params) in [
        ("default model", Params::default().wifi),
        ("fitted model", fit.to_params()),
    ] {
        let report = localise_survey(&survey, &params).expect("localises");
        let s = &report.summary;
        println!("{label}: {}, unknown {:?}", s.describe(), s.unknown_bssids);
        let (availability, top1, top3) =
            (s.availability.unwrap(), s.top1.unwrap(), s.top3.unwrap());
        // The crosscut's far end hears no known AP: availability is high but not total.
        assert!(availability > 0.8 && availability < 1.0, "{s:?}");
        assert!(top3 > top1 && top3 > 0.4, "{s:?}");
        assert!(s.median_error_m.is_some_and(|e| e < 4.0), "{s:?}");
        assert_eq!(s.unknown_bssids.len(), 2);
        for scan in &report.scans {
            let l = &scan.likelihood;
            if l.available() {
                let total: f64 = l.probability.iter().flatten().sum();
                assert!((total - 1.0).abs() < 1e-9);
                assert!(l.log_likelihood.iter().flatten().all(|v| v.is_finite()));
                assert_eq!(l.candidates, l.log_likelihood.iter().flatten().count());
                assert!(
                    l.candidates < l.log_likelihood.len(),
                    "constraints exclude nodes"
                );
            } else {
                assert!(l.failure.is_some());
                assert!(l.probability.iter().all(Option::is_none));
            }
        }
        let graph = survey.graph.as_ref().expect("graph");
        let text = report_json(&report, graph, &params).to_string();
        assert!(!text.contains("NaN") && !text.contains("inf"));
    }
}

/// The two-stage refinement of `survey`'s queries from the Wi-Fi coarse poses `coarse`.
fn two_stage(
    survey: &Survey,
    map: &RefineMap,
    params: &Params,
    coarse: &std::collections::HashMap<
        String,
        Result<timtam_core::wifi::WifiCoarse, timtam_core::wifi::WifiCoarseMiss>,
    >,
) -> (
    Vec<timtam_core::pipeline::QueryResult>,
    Vec<timtam_core::survey::SkippedFrame>,
) {
    refine_queries(
        survey,
        map,
        params,
        &CoarseSource::Wifi(coarse),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .expect("refines")
}

/// Applied refinements that ended further from the truth than their coarse pose.
fn harmful_count(results: &[timtam_core::pipeline::QueryResult]) -> usize {
    results
        .iter()
        .filter(|r| r.applied && r.error_m() > r.coarse_error_m())
        .count()
}

/// The complete two-stage system on a short rendered simulation: Wi-Fi and odometry
/// give each query its coarse pose and search window; the mosaic refines it.
#[test]
fn two_stage_wifi_then_mosaic_localises_the_queries() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        &SimConfig {
            length_m: 30.0,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    let params = Params::default();
    let graph = survey.graph.as_ref().expect("graph");
    let scene = WifiScene::new(
        graph,
        &survey.access_points,
        &survey.galleries,
        &params.wifi,
    );
    let coarse = query_coarse_poses(&survey, &scene, &WifiCoarseOptions::default());
    let (mut built, _) =
        build_in_memory(&survey, &params, &mut |_| {}, &AtomicBool::new(false)).expect("builds");
    let map = RefineMap::from_built(&mut built, params.mosaic.resolution_m).expect("layers");
    let (results, skipped) = two_stage(&survey, &map, &params, &coarse);
    let queries = survey
        .frames
        .iter()
        .filter(|f| f.role == timtam_core::Role::Query)
        .count();
    assert!(results.iter().all(|r| r.gt.is_some()));
    let coarse_mean = results
        .iter()
        .filter_map(|r| r.coarse_error_m())
        .sum::<f64>()
        / results.len().max(1) as f64;
    let succeeded = results
        .iter()
        .filter(|r| r.error_m().is_some_and(|e| e < SUCCESS_M))
        .count();
    let harmful = harmful_count(&results);
    println!(
        "two-stage: {queries} queries, {} with a Wi-Fi coarse pose (mean error {coarse_mean:.2} m), {succeeded} within {SUCCESS_M} m, {harmful} harmful, skipped {skipped:?}",
        results.len()
    );
    assert!(results.iter().all(|r| r.coarse_source == "wifi"));
    assert!(results.len() as f64 >= 0.9 * queries as f64);
    assert!(
        coarse_mean < 1.5,
        "Wi-Fi with odometry lands within a metre or so"
    );
    assert!(succeeded as f64 >= 0.9 * queries as f64);
    assert_eq!(harmful, 0);
    // Each query searched the window its Wi-Fi fit asked for, at least the default.
    assert!(results.iter().all(|r| r.window[0] >= params.refine.axial_m));

    // Without the query run's odometry: each query's position from the scans heard
    // near it, its heading from the gallery (both ways tried).
    let mut blind = survey.clone();
    for f in blind
        .data
        .frames
        .iter_mut()
        .filter(|f| f.role == timtam_core::Role::Query)
    {
        f.odom = None;
    }
    let coarse = query_coarse_poses(&blind, &scene, &WifiCoarseOptions::default());
    let with_pose: Vec<&timtam_core::wifi::WifiCoarse> =
        coarse.values().filter_map(|c| c.as_ref().ok()).collect();
    assert!(
        with_pose.len() as f64 >= 0.9 * queries as f64
            && with_pose.iter().all(|c| c.either_direction),
        "a coarse pose from the scans alone: {} of {queries}, misses {:?}",
        with_pose.len(),
        coarse
            .values()
            .filter_map(|c| c.as_ref().err())
            .collect::<Vec<_>>()
    );
    let mut calibrated = params.clone();
    calibrated.refine.confidence = timtam_core::params::ConfidenceKind::Calibrated;
    calibrated.refine.threshold = 0.9;
    let (results, _) = two_stage(&blind, &map, &calibrated, &coarse);
    let succeeded = results
        .iter()
        .filter(|r| r.error_m().is_some_and(|e| e < SUCCESS_M))
        .count();
    let harmful = harmful_count(&results);
    println!(
        "two-stage without query odometry: {} with a Wi-Fi coarse pose, {succeeded} within {SUCCESS_M} m, {harmful} harmful",
        results.len()
    );
    assert!(
        succeeded * 2 > queries,
        "most of them localised: {succeeded} of {queries}"
    );
    assert_eq!(harmful, 0);

    // Where the scans put a query metres off, beyond its window, the placed queries
    // beside it in time find it: every third coarse pose moved 6 m along x.
    let mut astray = coarse.clone();
    let mut moved: Vec<String> = Vec::new();
    let mut ids: Vec<&String> = coarse.keys().collect();
    ids.sort();
    for id in ids.into_iter().step_by(3) {
        if let Some(Ok(w)) = astray.get_mut(id) {
            w.pose.x += 6.0;
            moved.push(id.clone());
        }
    }
    let (results, _) = two_stage(&blind, &map, &calibrated, &astray);
    let found: Vec<&timtam_core::pipeline::QueryResult> = results
        .iter()
        .filter(|r| moved.contains(&r.frame_id) && r.error_m().is_some_and(|e| e < SUCCESS_M))
        .collect();
    let tracked = found.iter().filter(|r| r.tracked.is_some()).count();
    let harmful = harmful_count(&results);
    println!(
        "{} coarse poses moved 6 m: {} found again, {tracked} of them from the track; {harmful} harmful",
        moved.len(),
        found.len()
    );
    assert!(
        found.len() * 2 > moved.len(),
        "{} of {}",
        found.len(),
        moved.len()
    );
    // 6 m along the drift is beyond the scans' window; a few moved across the crosscut
    // land where a window still reaches.
    assert!(tracked * 3 >= moved.len(), "{tracked} of {}", moved.len());
    assert_eq!(harmful, 0);
    // The inspector searches a tracked query again from where the track put it.
    let again = results.iter().find(|r| r.tracked.is_some()).unwrap();
    let surface = timtam_core::pipeline::refine_again(&blind, &map, &calibrated, again).unwrap();
    assert!(surface.applied && surface.refined.distance(&again.refined) < 1e-9);
}

/// A hand-written survey with every awkward Wi-Fi case: a scan of unknown APs only, an
/// AP with a zero-length normal, a node exactly at an AP, an AP whose gallery has no
/// bounds, a node on another level.
#[test]
fn awkward_wifi_input_has_defined_behaviour() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let write = |name: &str, text: &str| std::fs::write(root.join(name), text).unwrap();
    write(
        "survey.json",
        r#"{"format": "timtam-survey/1", "name": "wifi edge cases", "cameras": [
            {"id": "c", "width": 64, "height": 48, "model": "pinhole",
             "fx": 50, "fy": 50, "cx": 32, "cy": 24, "distortion": [],
             "mount": {"x": 0, "y": 0, "theta": 0}, "ceiling_distance_m": 2}]}"#,
    );
    write("frames.csv", "frame_id,time_s,camera,image,role\n");
    write("galleries.csv", "gallery,z_min,z_max,width_m\nd1,0,5,5\n");
    write(
        "access_points.csv",
        "bssid,x,y,z,normal_x,normal_y,gallery\n\
         aa:00:00:00:00:01,0,0,2,0,0,d1\n\
         aa:00:00:00:00:02,10,0,2,0,1,d1\n",
    );
    write(
        "nodes.csv",
        "node_id,x,y,z,gallery\nat_ap,0,0,2,d1\nmid,5,2,1.5,d1\nfar,10,2,1.5,d1\nbelow,5,2,-18,d1\n",
    );
    write("edges.csv", "from,to\nat_ap,mid\nmid,far\n");
    write(
        "rssi.csv",
        "time_s,bssid,rssi_dbm\n\
         1,aa:00:00:00:00:01,-41\n\
         1,aa:00:00:00:00:02,-62\n\
         2,ff:ff:ff:ff:ff:01,-50\n\
         2,ff:ff:ff:ff:ff:02,-70\n\
         3,aa:00:00:00:00:02,-45\n",
    );
    let survey = Survey::load(root).expect("loads");
    assert!(
        survey
            .warnings
            .iter()
            .any(|w| w.to_string().contains("zero-length")),
        "{:?}",
        survey.warnings
    );
    let params = Params::default().wifi;
    let report = localise_survey(&survey, &params).expect("localises");
    assert!(report.warnings.iter().any(|w| w.contains("zero-length")));
    let [s1, s2, s3] = [&report.scans[0], &report.scans[1], &report.scans[2]];
    // Scan 1: strongest is the zero-normal AP: only the vertical test, so `below` is out.
    assert_eq!(s1.likelihood.candidates, 3);
    assert_eq!(s1.likelihood.log_likelihood[3], None);
    assert_eq!(
        s1.likelihood.best_node,
        Some(0),
        "the node at the AP, at d0"
    );
    // Scan 2: unknown APs only: a failure, both counted.
    assert!(!s2.likelihood.available());
    assert_eq!(s2.likelihood.unknown_bssids.len(), 2);
    // Scan 3: the second AP's wall faces +y: the node at the first AP (y = 0) is on the
    // wall plane, so still in front; the one below is excluded by height.
    assert_eq!(s3.likelihood.log_likelihood[3], None);
    assert_eq!(report.summary.unknown_readings, 2);
    assert!((report.summary.availability.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    assert_eq!(report.summary.median_error_m, None, "no ground truth");
    let graph = survey.graph.as_ref().expect("graph");
    let text = report_json(&report, graph, &params).to_string();
    assert!(!text.contains("NaN"));
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc["scans"][1]["available"], false);
    assert_eq!(
        doc["scans"][0]["log_likelihood"]["below"],
        serde_json::Value::Null
    );
    assert!(doc["scans"][0]["log_likelihood"]["at_ap"].is_f64());
    // The fit has no positioned readings: a clear error, not a NaN model.
    assert!(fit_path_loss(&survey.access_points, &survey.scans).is_err());
}
