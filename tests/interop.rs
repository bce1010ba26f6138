//! Interop, each checked against the other tool's own reader: the Rerun recording read
//! back with Rerun's decoder (same pinned version), the world files read with GDAL
//! (through rasterio, when installed), g2o written and read back, a g2o pose graph in the
//! public datasets' format parsed, GeoJSON with its local CRS.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use timtam_core::survey::Survey;

fn sample() -> Survey {
    Survey::load(&timtam_tests::sample_survey()).expect("sample loads")
}

/// Entity path → rows, over every chunk of an `.rrd`, decoded by Rerun's own decoder.
fn rrd_rows(path: &Path) -> BTreeMap<String, usize> {
    let file = std::io::BufReader::new(std::fs::File::open(path).expect("opens"));
    let mut rows = BTreeMap::new();
    for msg in re_log_encoding::DecoderApp::decode_lazy(file) {
        let msg = msg.expect("decodes");
        if let re_sdk::log::LogMsg::ArrowMsg(_, arrow) = msg {
            let chunk = re_sdk::log::Chunk::from_arrow_msg(&arrow).expect("a chunk");
            *rows.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
        }
    }
    rows
}

/// Builds, refines and records `survey` into the `.rrd` file `out`.
fn record(survey: &Survey, out: &Path) -> timtam_core::export::rerun::ExportSummary {
    timtam_core::export::rerun::export_survey(
        survey,
        &timtam_tests::params_without_registration(),
        &Default::default(),
        timtam_core::export::rerun::Sink::File(out),
        &AtomicBool::new(false),
    )
    .expect("exports")
}

#[test]
fn the_rerun_recording_reads_back_with_rerun_s_decoder() {
    let survey = sample();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sample.rrd");
    let summary = record(&survey, &out);
    assert!(!dir.path().join("sample.rrd.partial").exists());
    let rows = rrd_rows(&out);
    println!("{summary:?}\n{rows:#?}");
    for level in ["L1", "L2"] {
        for layer in ["mosaic", "validity", "weight"] {
            // One mesh, or one per tile of a level wider than a texture may be.
            let entity = format!("/world/{level}/{layer}");
            let meshes = rows
                .iter()
                .filter(|(path, _)| **path == entity || path.starts_with(&format!("{entity}/")))
                .map(|(_, n)| *n)
                .collect::<Vec<_>>();
            assert!(
                !meshes.is_empty() && meshes.iter().all(|&n| n == 1),
                "{level}/{layer}: {meshes:?}"
            );
        }
    }
    for path in [
        "/world/trajectory/anchored",
        "/world/trajectory/odometry",
        "/world/footprints",
        "/world/graph/edges",
        "/world/access_points",
    ] {
        assert_eq!(rows.get(path), Some(&1), "{path}");
    }
    let queries = summary.queries;
    assert_eq!(
        queries,
        survey.usable_frames(timtam_core::Role::Query).count()
    );
    for path in [
        "/world/queries/coarse",
        "/world/queries/refined",
        "/world/queries/gt",
        "/queries/image",
        "/queries/confidence",
        "/queries/error_m",
        "/queries/surface",
    ] {
        assert_eq!(rows.get(path), Some(&queries), "{path}: one row per query");
    }
    // The nodes: their static positions plus one colouring per scan.
    assert_eq!(rows.get("/world/graph/nodes"), Some(&(1 + summary.scans)));
    assert_eq!(rows.get("/wifi/scan"), Some(&summary.scans));
    assert!(summary.scans > 100);
}

/// Builds the map of `survey` into `dir` (without registration: the layers' places
/// and formats are what these tests check).
fn build(survey: &Survey, dir: &Path) -> timtam_core::pipeline::BuildReport {
    timtam_core::pipeline::build_map(
        survey,
        &timtam_tests::params_without_registration(),
        dir,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .expect("builds")
}

/// Runs Python with rasterio (GDAL underneath) on the sample's map; `None` when
/// rasterio is not installed, which fails the test under CI (`CI=true`, where `.ci/run`
/// installs it).
fn rasterio_reads(png: &Path) -> Option<serde_json::Value> {
    let script = r#"
import json, sys
try:
    import rasterio
except ImportError:
    print("MISSING")
    sys.exit(0)
import warnings
warnings.filterwarnings("ignore")
with rasterio.open(sys.argv[1]) as d:
    t = d.transform
    x, y = t * (0.5, 0.5)
    print(json.dumps({"x": x, "y": y, "a": t.a, "e": t.e, "width": d.width, "height": d.height, "driver": d.driver}))
"#;
    timtam_tests::python_json(script, &[png])
}

#[test]
fn a_recording_says_what_it_left_out() {
    // A copy of the sample without its pose graph: no Wi-Fi likelihoods to record.
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("survey");
    timtam_tests::copy_dir(&timtam_tests::sample_survey(), &copy);
    std::fs::remove_file(copy.join("nodes.csv")).unwrap();
    std::fs::remove_file(copy.join("edges.csv")).unwrap();
    let survey = Survey::load(&copy).expect("loads without a graph");
    let out = dir.path().join("no-graph.rrd");
    let summary = record(&survey, &out);
    assert!(out.exists());
    assert_eq!(summary.scans, 0);
    assert!(
        summary
            .left_out
            .iter()
            .any(|l| l.contains("Wi-Fi likelihoods") && l.contains("pose graph")),
        "{:?}",
        summary.left_out
    );
}

#[test]
fn world_files_place_the_layers_where_map_json_says_gdal_agrees() {
    let survey = sample();
    let dir = tempfile::tempdir().unwrap();
    let report = build(&survey, dir.path());
    let mut checked = 0;
    for level in &report.manifest.levels {
        for layer in [
            &level.layers.mosaic,
            &level.layers.validity,
            &level.layers.weight,
        ] {
            let png = dir.path().join(layer);
            // Our own reading of the world file first.
            let pgw = std::fs::read_to_string(png.with_extension("pgw")).expect("world file");
            let v: Vec<f64> = pgw.lines().map(|l| l.trim().parse().unwrap()).collect();
            let r = level.resolution_m;
            assert_eq!(v.len(), 6);
            assert!((v[0] - r).abs() < 1e-12 && (v[3] + r).abs() < 1e-12);
            assert!((v[4] - (level.x_min + 0.5 * r)).abs() < 1e-9);
            assert!((v[5] - (level.y_max - 0.5 * r)).abs() < 1e-9);
            // Then GDAL's.
            let Some(gdal) = rasterio_reads(&png) else {
                assert!(
                    std::env::var("CI").map_or(true, |v| v != "true"),
                    "rasterio (GDAL) is not installed: CI must run the GDAL check"
                );
                println!(
                    "skipped the GDAL check: rasterio is not installed (pip install rasterio); .ci/run installs it"
                );
                return;
            };
            assert!(
                (gdal["x"].as_f64().unwrap() - (level.x_min + 0.5 * r)).abs() < 1e-9,
                "{gdal}"
            );
            assert!(
                (gdal["y"].as_f64().unwrap() - (level.y_max - 0.5 * r)).abs() < 1e-9,
                "{gdal}"
            );
            assert!((gdal["a"].as_f64().unwrap() - r).abs() < 1e-12, "{gdal}");
            assert!((gdal["e"].as_f64().unwrap() + r).abs() < 1e-12, "{gdal}");
            assert_eq!(gdal["width"].as_u64(), Some(level.width as u64));
            assert_eq!(gdal["height"].as_u64(), Some(level.height as u64));
            checked += 1;
        }
    }
    println!("GDAL (rasterio) placed {checked} layers where map.json says");
    assert_eq!(checked, 6);
}

#[test]
fn g2o_round_trip_and_a_public_format_graph() {
    let survey = sample();
    let noise = timtam_core::anchors::AdjustmentNoise::default();
    let poses =
        timtam_core::anchors::solve_reference_poses(&survey.frames, &survey.all_anchors(), &noise);
    let (text, ids) = timtam_core::export::trajectory_g2o(&survey, &poses, &noise);
    let placed = poses.world_from_vehicle.iter().flatten().count();
    assert!(placed > 100, "{placed}");
    assert_eq!(ids.len(), placed);
    let g = timtam_core::survey::parse_g2o(Path::new("trajectory.g2o"), &text).expect("parses");
    assert_eq!(g.vertices.len(), placed);
    assert!(
        g.edges.len() >= 108,
        "consecutive frames of a level are joined"
    );
    // Identical graph: the vertices are the anchored poses, written and read exactly.
    for (v, id) in g.vertices.iter().zip(&ids) {
        let i = survey
            .frames
            .iter()
            .position(|f| &f.frame_id == id)
            .unwrap();
        let p = poses.world_from_vehicle[i].unwrap();
        assert_eq!((v.position[0], v.position[1], v.yaw), (p.x, p.y, p.theta));
    }
    assert!(
        g.edges
            .iter()
            .all(|e| e.information.len() == 6 && e.information[0] > 0.0)
    );
    let again = timtam_core::survey::write_g2o(
        &g.vertices
            .iter()
            .map(|v| timtam_core::Pose2::new(v.position[0], v.position[1], v.yaw))
            .collect::<Vec<_>>(),
        &[],
    );
    let g2 = timtam_core::survey::parse_g2o(Path::new("again.g2o"), &again).unwrap();
    assert_eq!(g2.vertices, g.vertices);

    // A public dataset: an excerpt of the Intel Research Lab graph (2-D), and a graph in
    // the public 3-D datasets' format (see tests/data/README.md).
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
    for (file, vertices, edges, three_d) in [
        ("intel_excerpt.g2o", 9, 8, false),
        ("se3_format.g2o", 5, 5, true),
    ] {
        let path = dir.join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        let g = timtam_core::survey::parse_g2o(&path, &text).expect(file);
        assert_eq!(g.vertices.len(), vertices, "{file}");
        assert_eq!(g.edges.len(), edges, "{file}");
        assert_eq!(g.vertices.iter().all(|v| v.quaternion.is_some()), three_d);
        let graph = g.to_pose_graph(&[]);
        assert_eq!(
            graph.edges.len(),
            edges,
            "every edge joins two of its vertices"
        );
        if !three_d {
            // The dataset's vertices are its odometry composed: each edge's measurement
            // is the relative pose of its two vertices, to the file's precision.
            for e in &g.edges {
                let v = |id: i64| g.vertices.iter().find(|v| v.id == id).unwrap();
                let (a, b) = (v(e.from), v(e.to));
                let pa = timtam_core::Pose2::new(a.position[0], a.position[1], a.yaw);
                let pb = timtam_core::Pose2::new(b.position[0], b.position[1], b.yaw);
                let d = pa.between(&pb);
                assert!((d.x - e.measurement[0]).abs() < 0.02, "{e:?} vs {d:?}");
                assert!((d.y - e.measurement[1]).abs() < 0.02, "{e:?} vs {d:?}");
                assert_eq!(e.information.len(), 6);
            }
        }
    }
    // A malformed line is an error naming the line.
    let bad = "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n";
    let e = timtam_core::survey::parse_g2o(Path::new("bad.g2o"), bad)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.g2o:2:"), "{e}");
}

#[test]
fn geojson_layers_hold_one_geometry_type_each_with_ids_and_levels_gdal_agrees() {
    let survey = sample();
    let poses = timtam_core::anchors::solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &Default::default(),
    );
    let layers = timtam_core::export::geojson_layers(
        &survey,
        &survey.all_anchors(),
        &[],
        &timtam_core::survey::gallery_levels(&survey, &poses.world_from_vehicle),
    );
    let count = |name: &str| {
        layers
            .iter()
            .find(|l| l.name == name)
            .map_or(0, |l| l.document["features"].as_array().unwrap().len())
    };
    let graph = survey.graph.as_ref().unwrap();
    assert_eq!(count("anchors"), survey.all_anchors().len());
    assert_eq!(count("nodes"), graph.nodes.len());
    assert_eq!(count("edges"), graph.edges.len());
    assert_eq!(count("access_points"), survey.access_points.len());
    let levels: std::collections::BTreeSet<Option<String>> = survey.levels().into_iter().collect();
    let mut with_level = 0;
    for layer in &layers {
        let doc = &layer.document;
        assert!(
            doc["crs"]["properties"]["name"]
                .as_str()
                .unwrap()
                .contains("metre")
        );
        for f in doc["features"].as_array().unwrap() {
            assert_eq!(f["geometry"]["type"], layer.geometry, "{}", layer.name);
            let p = &f["properties"];
            assert!(p["id"].is_string(), "{}: {p}", layer.name);
            // Every feature says its level: one of the survey's, or null (a ramp).
            let level: Option<String> = serde_json::from_value(p["level"].clone()).unwrap();
            assert!(
                p.get("level").is_some() && (level.is_none() || levels.contains(&level)),
                "{p}"
            );
            with_level += usize::from(level.is_some());
        }
    }
    // The sample's two levels: its nodes and access points split between them.
    let on = |layer: &str, level: &str| {
        layers
            .iter()
            .filter(|l| l.name == layer)
            .flat_map(|l| l.document["features"].as_array().unwrap().clone())
            .filter(|f| f["properties"]["level"] == level)
            .count()
    };
    assert!(on("nodes", "L1") > 0 && on("nodes", "L2") > 0);
    assert!(on("access_points", "L1") > 0 && on("access_points", "L2") > 0);
    assert!(with_level > count("nodes"), "{with_level}");

    // GDAL reads each file as one layer of one geometry type.
    let dir = tempfile::tempdir().unwrap();
    let paths = timtam_core::export::write_geojson(dir.path(), &layers).unwrap();
    let script = r#"
import json, sys
try:
    import pyogrio
except ImportError:
    print("MISSING")
    sys.exit(0)
out = {}
for path in sys.argv[1:]:
    layers = pyogrio.list_layers(path)
    info = pyogrio.read_info(path)
    out[path] = {"layers": len(layers), "geometry": info["geometry_type"], "features": info["features"], "fields": list(info["fields"])}
print(json.dumps(out))
"#;
    let output = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(&paths)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&output.stdout).trim().to_string();
    if text == "MISSING" || !output.status.success() {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "pyogrio (GDAL) is not installed: CI must run the GeoJSON check: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        println!("skipped the GDAL check: pyogrio is not installed (pip install pyogrio)");
        return;
    }
    let gdal: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (layer, path) in layers.iter().zip(&paths) {
        let info = &gdal[path.to_str().unwrap()];
        let geometry = info["geometry"].as_str().unwrap();
        println!("{}: {geometry}, {} features", layer.name, info["features"]);
        assert_eq!(info["layers"], 1);
        assert!(
            geometry.starts_with(layer.geometry),
            "{}: {geometry}",
            layer.name
        );
        assert_eq!(
            info["features"].as_u64().unwrap() as usize,
            layer.document["features"].as_array().unwrap().len()
        );
        let fields: Vec<&str> = info["fields"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f.as_str().unwrap())
            .collect();
        assert!(
            fields.contains(&"level") && fields.contains(&"id"),
            "{fields:?}"
        );
    }
}

/// What GDAL (through rasterio) makes of a GeoTIFF: CRS, nodata, transform, and a
/// digest of the values and of the mask it reads; `None` without rasterio.
fn rasterio_reads_geotiff(tif: &Path) -> Option<serde_json::Value> {
    let script = r#"
import json, sys
try:
    import rasterio
    import numpy as np
except ImportError:
    print("MISSING")
    sys.exit(0)
with rasterio.open(sys.argv[1]) as d:
    band = d.read(1)
    mask = d.dataset_mask()
    t = d.transform
    print(json.dumps({
        "driver": d.driver, "dtype": d.dtypes[0], "width": d.width, "height": d.height,
        "crs": d.crs.to_wkt() if d.crs else None,
        "nodata": d.nodata,
        "mask_flags": [f.name for f in d.mask_flag_enums[0]],
        "x0": t.c, "y0": t.f, "a": t.a, "e": t.e,
        "masked": int((mask == 0).sum()), "valid": int((mask == 255).sum()),
        "sum_valid": int(band[mask == 255].astype(np.int64).sum()),
        "zero_where_masked": bool((band[mask == 0] == 0).all()),
        "zero_where_valid": int((band[mask == 255] == 0).sum()),
    }))
"#;
    timtam_tests::python_json(script, &[tif])
}

#[test]
fn geotiff_layers_carry_the_local_crs_nodata_and_validity_mask_gdal_reads() {
    let survey = sample();
    let dir = tempfile::tempdir().unwrap();
    build(&survey, dir.path());
    let map = timtam_core::map::Map::load(dir.path()).unwrap();
    let out = dir.path().join("gis");
    let written =
        timtam_core::export::geotiff::write_map(&map, &out, None, &|_, _| {}).expect("writes");
    assert_eq!(written.len(), 2 * map.manifest.levels.len());
    let mut checked = 0;
    for level in &map.manifest.levels {
        let layers = map.read_layers(level).unwrap();
        let valid = layers.v.iter().filter(|&&v| v != 0).count();
        let mosaic_sum: u64 = layers
            .m
            .iter()
            .zip(&layers.v)
            .filter(|(_, v)| **v != 0)
            .map(|(&m, _)| u64::from(m.max(1)))
            .sum();
        let weight_sum: u64 = layers
            .w
            .iter()
            .zip(&layers.v)
            .filter(|(_, v)| **v != 0)
            .map(|(&w, _)| u64::from(w))
            .sum();
        for (file, dtype, sum) in [
            ("mosaic.tif", "uint8", mosaic_sum),
            ("weight.tif", "uint16", weight_sum),
        ] {
            // Each level's GeoTIFFs are in the folder its PNGs are in.
            let folder = level.layers.mosaic.split('/').next().unwrap();
            let tif = out.join(folder).join(file);
            assert!(written.contains(&tif));
            assert!(tif.exists(), "{}", tif.display());
            let Some(gdal) = rasterio_reads_geotiff(&tif) else {
                assert!(
                    std::env::var("CI").map_or(true, |v| v != "true"),
                    "rasterio (GDAL) is not installed: CI must run the GeoTIFF check"
                );
                println!("skipped the GeoTIFF check: rasterio is not installed");
                return;
            };
            let r = level.resolution_m;
            assert_eq!(gdal["driver"], "GTiff", "{gdal}");
            assert_eq!(gdal["dtype"], dtype, "{gdal}");
            assert_eq!(gdal["width"].as_u64(), Some(u64::from(level.width)));
            assert_eq!(gdal["height"].as_u64(), Some(u64::from(level.height)));
            let crs = gdal["crs"].as_str().expect("a CRS");
            assert!(
                crs.contains(timtam_core::export::geotiff::CRS_NAME),
                "the local engineering CRS by name: {crs}"
            );
            assert!(crs.contains(r#"UNIT["metre",1"#), "in metres: {crs}");
            assert_eq!(gdal["nodata"].as_f64(), Some(0.0), "{gdal}");
            assert_eq!(
                gdal["mask_flags"],
                serde_json::json!(["per_dataset"]),
                "{gdal}"
            );
            assert!(
                (gdal["x0"].as_f64().unwrap() - level.x_min).abs() < 1e-9,
                "{gdal}"
            );
            assert!(
                (gdal["y0"].as_f64().unwrap() - level.y_max).abs() < 1e-9,
                "{gdal}"
            );
            assert!((gdal["a"].as_f64().unwrap() - r).abs() < 1e-12);
            assert!((gdal["e"].as_f64().unwrap() + r).abs() < 1e-12);
            // The mask is the validity layer, pixel for pixel in count, and the values
            // under it are the map's.
            assert_eq!(gdal["valid"].as_u64(), Some(valid as u64), "{gdal}");
            assert_eq!(
                gdal["masked"].as_u64(),
                Some(u64::from(level.width) * u64::from(level.height) - valid as u64)
            );
            assert_eq!(gdal["sum_valid"].as_u64(), Some(sum), "{file}: {gdal}");
            assert_eq!(gdal["zero_where_masked"], true, "nodata outside the mask");
            if file == "mosaic.tif" {
                assert_eq!(
                    gdal["zero_where_valid"].as_u64(),
                    Some(0),
                    "0 is only nodata"
                );
            }
            checked += 1;
        }
    }
    println!("GDAL read {checked} GeoTIFF layers with the local CRS, nodata 0 and the mask");
    assert_eq!(checked, 2 * map.manifest.levels.len());
}

#[test]
fn the_recording_places_each_mosaic_on_its_level_s_back_at_full_resolution_in_grey() {
    let survey = sample();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sample.rrd");
    record(&survey, &out);
    // The map the recording was made from, built the same way.
    let map_dir = dir.path().join("map");
    let report = build(&survey, &map_dir);
    // The sample's galleries: L1's drift and crosscut have their back at 5.5 m, L2's
    // drift at -14.5 m (galleries.csv); the ramp between belongs to neither.
    for (level, back) in [("L1", 5.5f32), ("L2", -14.5f32)] {
        let meshes = timtam_tests::rrd_meshes(&out, &format!("/world/{level}/mosaic"));
        assert!(!meshes.is_empty(), "{level}: a mosaic");
        let mut texels = 0u64;
        for (entity, (heights, formats)) in &meshes {
            assert!(!heights.is_empty(), "{entity}: vertices");
            assert!(
                heights.iter().all(|z| (z - back).abs() < 1e-4),
                "{entity} at {heights:?}, its back at {back}"
            );
            for (w, h, model) in formats {
                assert_eq!(model, "Some(L)", "{entity}: one grey channel");
                texels += u64::from(*w) * u64::from(*h);
            }
        }
        let built = report
            .manifest
            .levels
            .iter()
            .find(|l| l.level.as_deref() == Some(level))
            .unwrap();
        assert_eq!(
            texels,
            u64::from(built.width) * u64::from(built.height),
            "{level}: every map pixel is a texel (full resolution)"
        );
        println!(
            "{level}: mosaic at z = {back} m in {} mesh(es), {texels} texels",
            meshes.len()
        );
    }
}
