//! A curator's edits on the sample survey: an excluded frame leaves the map and the
//! poses and is listed as skipped; a `no_map` polygon empties the validity inside it
//! and changes nothing outside; a `no_match` polygon over a strip of changed ceiling
//! gives the refinement its accuracy back there; bad files are named; `map.json`
//! records what the map was built from.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::params::Params;
use timtam_core::survey::{Mask, MaskKind, Role, Survey};

/// The pose solve does not see masks' `no_map`; registration is left out for speed.
fn params() -> Params {
    timtam_tests::params_without_registration()
}

/// Per level: name, bounds origin (c0, q0), width, and the M, V, W layers.
type Layers = Vec<(Option<String>, i64, i64, u32, Vec<u8>, Vec<u8>, Vec<u16>)>;

fn layers(survey: &Survey) -> Layers {
    let (mut built, _) = timtam_core::pipeline::build_in_memory(
        survey,
        &params(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    built
        .levels
        .iter_mut()
        .map(|l| {
            let b = l.bounds;
            let (m, v, w) = l.read_rect(b).unwrap();
            (l.level.clone(), b.c0, b.q0, b.width, m, v, w)
        })
        .collect()
}

fn square(kind: MaskKind, level: &str, x0: f64, y0: f64, x1: f64, y1: f64) -> Mask {
    Mask {
        kind,
        level: Some(level.into()),
        rings: vec![vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]],
    }
}

#[test]
fn a_no_map_polygon_empties_the_validity_inside_and_changes_nothing_outside() {
    let sample = Survey::load(&timtam_tests::sample_survey()).unwrap();
    let before = layers(&sample);
    let mask = square(MaskKind::NoMap, "L1", 10.0, -1.0, 12.0, 1.5);
    let after = layers(&sample.with_masks(vec![mask.clone()]));
    assert_eq!(before.len(), after.len());
    let r = 0.01;
    let (mut inside, mut inside_before) = (0, 0);
    for (b, a) in before.iter().zip(&after) {
        assert_eq!(
            (&b.0, b.1, b.2, b.3),
            (&a.0, a.1, a.2, a.3),
            "same level bounds"
        );
        let width = b.3 as usize;
        for i in 0..b.5.len() {
            let (c, q) = (b.1 + (i % width) as i64, b.2 + (i / width) as i64);
            let centre = [(c as f64 + 0.5) * r, -(q as f64 + 0.5) * r];
            if b.0.as_deref() == Some("L1") && mask.contains(centre) {
                inside += 1;
                inside_before += (b.5[i] != 0) as usize;
                assert_eq!(a.5[i], 0, "valid inside the no_map polygon");
            } else {
                assert!(
                    a.4[i] == b.4[i] && a.5[i] == b.5[i] && a.6[i] == b.6[i],
                    "pixel {i} of {:?} changed outside the polygon",
                    b.0
                );
            }
        }
    }
    assert!(
        inside > 40_000 && inside_before > 40_000,
        "{inside} {inside_before}"
    );
}

#[test]
fn an_excluded_frame_leaves_the_map_and_the_poses_and_is_listed_as_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let survey_dir = dir.path().join("survey");
    timtam_tests::copy_dir(&timtam_tests::sample_survey(), &survey_dir);
    std::fs::write(
        survey_dir.join("exclusions.csv"),
        "frame_id,reason\nr00010,blurred\nr00011,vehicle parked under the camera\n",
    )
    .unwrap();
    let survey = Survey::load(&survey_dir).unwrap();
    assert!(survey.is_excluded("r00010") && !survey.is_excluded("r00012"));
    let out = dir.path().join("map");
    let report = timtam_core::pipeline::build_map(
        &survey,
        &params(),
        &out,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let skipped: Vec<_> = report
        .skipped
        .iter()
        .filter(|s| s.frame_id.starts_with("r0001"))
        .collect();
    assert_eq!(skipped.len(), 2, "{:?}", report.skipped);
    assert_eq!(skipped[0].reason, "excluded (exclusions.csv): blurred");
    let poses = std::fs::read_to_string(out.join("reference_poses.csv")).unwrap();
    assert!(!poses.contains("r00010,") && !poses.contains("r00011,") && poses.contains("r00012,"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("map.json")).unwrap()).unwrap();
    let used = json["frames_used"].as_u64().unwrap() as usize;
    let references = survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Reference)
        .count();
    assert_eq!(used, references - 2);
    // map.json says what it was built from.
    let p = &json["provenance"];
    assert_eq!(p["used"]["exclusions"], 2);
    assert_eq!(p["timtam_version"], env!("CARGO_PKG_VERSION"));
    let files = &p["surveys"][0]["files"];
    assert_eq!(files["exclusions.csv"].as_str().unwrap().len(), 64);
    assert!(files["masks.geojson"].is_null());
    let map = timtam_core::map::Map::load(&out).unwrap();
    let provenance = map.manifest.provenance.unwrap();
    use timtam_core::provenance::{SurveyState, check};
    assert_eq!(check(&provenance, dir.path())[0].1, SurveyState::Unchanged);
    std::fs::write(
        survey_dir.join("exclusions.csv"),
        "frame_id,reason\nr00010,blurred\n",
    )
    .unwrap();
    assert_eq!(
        check(&provenance, dir.path())[0].1,
        SurveyState::Changed(vec!["exclusions.csv".into()])
    );
}

#[test]
fn bad_curation_files_are_named_by_file_and_line_or_feature() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("survey");
    timtam_tests::copy_dir(&timtam_tests::sample_survey(), &root);
    std::fs::write(
        root.join("exclusions.csv"),
        "frame_id,reason\nr00001,x\nnope,y\n",
    )
    .unwrap();
    let err = Survey::load(&root).unwrap_err().to_string();
    assert!(
        err.contains("exclusions.csv:3: `frame_id`: no frame `nope`"),
        "{err}"
    );
    std::fs::remove_file(root.join("exclusions.csv")).unwrap();
    let bowtie = r#"{"type":"FeatureCollection","features":[
        {"type":"Feature","properties":{"kind":"no_map","level":"L1"},"geometry":{"type":"Polygon","coordinates":[[[0,0],[1,0],[1,1],[0,1],[0,0]]]}},
        {"type":"Feature","properties":{"kind":"no_match","level":"L1"},"geometry":{"type":"Polygon","coordinates":[[[0,0],[2,2],[2,0],[0,2],[0,0]]]}}]}"#;
    std::fs::write(root.join("masks.geojson"), bowtie).unwrap();
    let err = Survey::load(&root).unwrap_err().to_string();
    assert!(
        err.contains(
            "masks.geojson: `features[1].geometry.coordinates[0]`: the ring intersects itself"
        ),
        "{err}"
    );
    let open = bowtie.replace("[[[0,0],[2,2],[2,0],[0,2],[0,0]]]", "[[[0,0],[2,2],[2,0]]]");
    std::fs::write(root.join("masks.geojson"), open).unwrap();
    let err = Survey::load(&root).unwrap_err().to_string();
    assert!(
        err.contains("features[1]") && err.contains("4 at least"),
        "{err}"
    );
    let level = bowtie
        .replace(
            "[[[0,0],[2,2],[2,0],[0,2],[0,0]]]",
            "[[[0,0],[2,0],[2,2],[0,0]]]",
        )
        .replace(r#""no_match","level":"L1""#, r#""no_match","level":"L7""#);
    std::fs::write(root.join("masks.geojson"), level).unwrap();
    let err = Survey::load(&root).unwrap_err().to_string();
    assert!(
        err.contains("features[1].properties.level")
            && err.contains("unknown level `L7` (frames.csv has L1, L2)"),
        "{err}"
    );
}

/// The query images with a strip of the ceiling changed: every pixel that sees world
/// `x` in `x0..x1` on `level` shows instead the ceiling 0.3 m further along (a decoy
/// that pulls a fit off, the worst a changed patch of self-similar rock can do). The
/// map still shows the old ceiling there.
fn change_strip(root: &Path, survey: &Survey, level: &str, x0: f64, x1: f64) -> usize {
    let mut changed = 0;
    for f in survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query && f.level.as_deref() == Some(level))
    {
        let Some(gt) = f.gt else { continue };
        let camera = survey.camera(f);
        let path = survey.image_path(f);
        let original = image::open(&path).unwrap().to_luma8();
        let mut img = original.clone();
        let mut any = false;
        for (u, v, px) in img.enumerate_pixels_mut() {
            let Some([x, y]) = camera.pixel_to_world(&gt, [u as f64, v as f64]) else {
                continue;
            };
            if !(x0..x1).contains(&x) {
                continue;
            }
            let Some([su, sv]) = camera.world_to_pixel(&gt, [x + 0.3, y]) else {
                continue;
            };
            let (su, sv) = (su.round() as i64, sv.round() as i64);
            let value = if su >= 0
                && sv >= 0
                && (su as u32) < original.width()
                && (sv as u32) < original.height()
            {
                original.get_pixel(su as u32, sv as u32)[0]
            } else {
                128
            };
            *px = image::Luma([value]);
            any = true;
        }
        if any {
            img.save(root.join(&f.image)).unwrap();
            changed += 1;
        }
    }
    changed
}

fn refine(survey: &Survey) -> Vec<timtam_core::pipeline::QueryResult> {
    let (mut built, _) = timtam_core::pipeline::build_in_memory(
        survey,
        &params(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let map = timtam_core::refine::RefineMap::from_built(&mut built, 0.01).unwrap();
    let noise = timtam_core::evaluate::CoarseNoise::default();
    let source = timtam_core::pipeline::CoarseSource::Survey(
        &noise,
        timtam_core::pipeline::WindowKind::Sigma,
    );
    let (results, _) = timtam_core::pipeline::refine_queries(
        survey,
        &map,
        &params(),
        &source,
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    results
}

#[test]
fn a_no_match_polygon_over_a_changed_strip_gives_the_refinement_its_accuracy_back() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("survey");
    let config = timtam_core::simulate::SimConfig {
        seed: 21,
        length_m: 24.0,
        query_spacing_m: 0.4,
        ..Default::default()
    };
    timtam_core::simulate::simulate(&config, &root).unwrap();
    let sim = Survey::load(&root).unwrap();
    // A strip across the main drift, where the query run drives.
    let mut xs: Vec<f64> = sim
        .frames
        .iter()
        .filter(|f| f.role == Role::Query && f.level.as_deref() == Some("L1"))
        .filter_map(|f| f.gt.map(|g| g.x))
        .collect();
    xs.sort_by(f64::total_cmp);
    let centre = xs[xs.len() / 2];
    let (x0, x1) = (centre - 0.5, centre + 0.5);
    let changed = change_strip(&root, &sim, "L1", x0, x1);
    assert!(changed >= 5, "{changed} query frames see the strip");
    let survey = Survey::load(&root).unwrap();
    let affected: Vec<String> = survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query && f.level.as_deref() == Some("L1"))
        .filter(|f| f.gt.is_some_and(|g| (g.x - centre).abs() < 1.5))
        .map(|f| f.frame_id.clone())
        .collect();
    // (applied, final error) of the queries near the strip.
    let outcome = |results: &[timtam_core::pipeline::QueryResult]| -> Vec<(bool, f64)> {
        results
            .iter()
            .filter(|r| affected.contains(&r.frame_id))
            .map(|r| (r.applied, r.error_m().unwrap()))
            .collect()
    };
    let plain = outcome(&refine(&survey));
    let strip = Mask {
        kind: MaskKind::NoMatch,
        level: Some("L1".into()),
        rings: vec![vec![
            [x0, -50.0],
            [x1, -50.0],
            [x1, 50.0],
            [x0, 50.0],
            [x0, -50.0],
        ]],
    };
    let masked = outcome(&refine(&survey.with_masks(vec![strip])));
    eprintln!(
        "queries near the strip (applied, final error m): without the mask {plain:?}; with it {masked:?}"
    );
    assert!(plain.len() >= 5 && masked.len() == plain.len());
    let worst = |o: &[(bool, f64)]| o.iter().map(|x| x.1).fold(0.0, f64::max);
    // The changed strip makes the refinement unsure: some queries keep their coarse
    // pose, decimetres off. With the strip masked, every one is applied, to millimetres.
    assert!(worst(&plain) > 0.05, "{plain:?}");
    assert!(
        masked.iter().all(|&(applied, e)| applied && e < 0.01),
        "{masked:?}"
    );
}
