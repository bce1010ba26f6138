//! The `timtam` command line, run as a user would run it.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "cli/plan.rs"]
mod plan;

fn timtam() -> Command {
    Command::new(env!("CARGO_BIN_EXE_timtam"))
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Where this test binary keeps what its tests share (below the target folder).
fn shared_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `PARAMS.json` with the frames' registration off. Registering the sample's 213 pairs
/// is most of a build's time and not what the tests that pass this are about: the
/// registration is checked by [`sample_map`]'s tests and `tests/register.rs`.
fn no_registration() -> &'static Path {
    static FILE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    FILE.get_or_init(|| {
        let path = shared_dir().join("no-registration.json");
        std::fs::write(&path, r#"{"register": {"neighbours": 0}}"#).unwrap();
        path
    })
}

/// `timtam build SURVEY --out OUT` with the frames' registration off ([`no_registration`]).
fn build_without_registration(survey: &Path, out: &Path) -> Command {
    let mut cmd = timtam();
    cmd.arg("build")
        .arg(survey)
        .arg("--out")
        .arg(out)
        .arg("--params")
        .arg(no_registration());
    cmd
}

/// The sample's map as `timtam build SAMPLE --out MAP` writes it with the default
/// parameters, built once for the tests that only read it, with the build's stderr.
fn sample_map() -> &'static (PathBuf, String) {
    static MAP: std::sync::OnceLock<(PathBuf, String)> = std::sync::OnceLock::new();
    MAP.get_or_init(|| {
        let map = shared_dir().join("sample-map");
        let stderr = run_ok(timtam().arg("build").arg(sample()).arg("--out").arg(&map));
        (map, stderr)
    })
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "failed: {stderr}");
    stderr
}

/// Runs `cmd`, which must succeed; its standard output.
fn run_stdout(cmd: &mut Command) -> String {
    let out = cmd.output().expect("runs");
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("runs");
    assert!(!out.status.success(), "should fail");
    let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(stderr.lines().count(), 1, "one-line error, got: {stderr}");
    stderr
}

#[test]
fn build_writes_the_map_folder() {
    let (out, _) = sample_map();
    let map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("map.json")).unwrap()).unwrap();
    assert_eq!(map["format"], "timtam-map/1");
    assert!(map["frames_used"].as_u64().unwrap() >= 100);
    assert!(map["frames_skipped"].as_array().unwrap().is_empty());
    assert_eq!(map["params"]["mosaic"]["resolution_m"], 0.01);
    let levels = map["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 2);
    for level in levels {
        for key in [
            "level",
            "resolution_m",
            "x_min",
            "y_max",
            "width",
            "height",
            "layers",
        ] {
            assert!(level.get(key).is_some(), "level lacks `{key}`");
        }
        let r = level["resolution_m"].as_f64().unwrap();
        let (x_min, y_max) = (
            level["x_min"].as_f64().unwrap(),
            level["y_max"].as_f64().unwrap(),
        );
        for layer in ["mosaic", "validity", "weight"] {
            let rel = level["layers"][layer].as_str().unwrap();
            let png = out.join(rel);
            let img = image::open(&png).unwrap();
            assert_eq!(
                (img.width() as u64, img.height() as u64),
                (
                    level["width"].as_u64().unwrap(),
                    level["height"].as_u64().unwrap()
                )
            );
            match layer {
                "weight" => assert!(
                    matches!(img, image::DynamicImage::ImageLuma16(_)),
                    "weight is 16-bit"
                ),
                _ => assert!(
                    matches!(img, image::DynamicImage::ImageLuma8(_)),
                    "{layer} is 8-bit"
                ),
            }
            if layer == "validity" {
                assert!(img.to_luma8().as_raw().iter().all(|&v| v == 0 || v == 255));
            }
            let pgw = std::fs::read_to_string(png.with_extension("pgw")).unwrap();
            let v: Vec<f64> = pgw.lines().map(|l| l.parse().unwrap()).collect();
            assert_eq!(v.len(), 6);
            assert!(
                (v[0] - r).abs() < 1e-12 && v[1] == 0.0 && v[2] == 0.0 && (v[3] + r).abs() < 1e-12
            );
            assert!(
                (v[4] - (x_min + r / 2.0)).abs() < 1e-9 && (v[5] - (y_max - r / 2.0)).abs() < 1e-9
            );
        }
    }
}

#[test]
fn skipped_frames_are_listed_and_a_failed_build_keeps_the_previous_map() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    std::fs::write(survey.join("images/r00003.jpg"), b"broken").unwrap();
    let out = tmp.path().join("map");
    let stderr = run_ok(&mut build_without_registration(&survey, &out));
    assert_eq!(
        stderr.lines().filter(|l| l.contains("r00003")).count(),
        1,
        "stderr names the skipped frame once: {stderr}"
    );
    let text = std::fs::read_to_string(out.join("map.json")).unwrap();
    let map: serde_json::Value = serde_json::from_str(&text).unwrap();
    let skipped = map["frames_skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0]["frame_id"], "r00003");

    let params = tmp.path().join("params.json");
    std::fs::write(&params, r#"{"mosaic": {"l_patch": 4}}"#).unwrap();
    let err = run_err(
        timtam()
            .arg("build")
            .arg(&survey)
            .arg("--out")
            .arg(&out)
            .arg("--params")
            .arg(&params),
    );
    assert!(
        err.contains("mosaic.l_patch") && err.contains("must be odd"),
        "{err}"
    );
    std::fs::write(&params, r#"{"mosaic": {"gama_r": 4}}"#).unwrap();
    let err = run_err(
        timtam()
            .arg("build")
            .arg(&survey)
            .arg("--out")
            .arg(&out)
            .arg("--params")
            .arg(&params),
    );
    assert!(err.contains("unknown field `gama_r`"), "{err}");
    assert_eq!(
        std::fs::read_to_string(out.join("map.json")).unwrap(),
        text,
        "the previous map is intact"
    );
}

#[test]
fn bad_survey_is_a_one_line_error_naming_file_line_and_column() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    let frames = std::fs::read_to_string(survey.join("frames.csv")).unwrap();
    std::fs::write(
        survey.join("frames.csv"),
        frames.replacen(",cam_m,", ",cam_q,", 1),
    )
    .unwrap();
    let err = run_err(
        timtam()
            .arg("build")
            .arg(&survey)
            .arg("--out")
            .arg(tmp.path().join("m")),
    );
    assert!(
        err.contains("frames.csv:2: `camera`: unknown camera `cam_q`"),
        "{err}"
    );
}

#[test]
fn simulate_refuses_a_folder_that_is_not_a_survey() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("thesis.tex"), "keep me").unwrap();
    let err = run_err(
        timtam()
            .arg("simulate")
            .arg(tmp.path())
            .arg("--length-m")
            .arg("20"),
    );
    assert!(err.contains("is not empty and holds no survey"), "{err}");
    let err = run_err(
        timtam()
            .arg("simulate")
            .arg(tmp.path().join("s"))
            .arg("--length-m")
            .arg("3"),
    );
    assert!(err.contains("length must be between"), "{err}");
}

#[test]
fn refine_and_eval_write_the_documented_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let (map, _) = sample_map();
    let out = tmp.path().join("refine.json");
    run_ok(
        timtam()
            .arg("refine")
            .arg(map)
            .arg(sample())
            .arg("--json")
            .arg(&out),
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["format"], "timtam-refine/1");
    let results = doc["results"].as_array().unwrap();
    assert!(results.len() >= 10);
    for r in results {
        for key in [
            "frame_id",
            "coarse",
            "refined",
            "final",
            "applied",
            "score",
            "confidence",
            "gt",
            "time_ms",
        ] {
            assert!(r.get(key).is_some(), "result lacks `{key}`");
        }
        assert_eq!(r["coarse"].as_array().unwrap().len(), 3);
    }
    let applied = results.iter().filter(|r| r["applied"] == true).count();
    assert!(applied * 2 > results.len(), "most sample queries refine");

    let out = tmp.path().join("eval.json");
    run_ok(
        timtam()
            .arg("eval")
            .arg(sample())
            .arg("--json")
            .arg(&out)
            .arg("--params")
            .arg(no_registration()),
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["format"], "timtam-eval/1");
    for key in [
        "queries",
        "applied",
        "harmful",
        "coarse_error_m",
        "refined_error_m",
        "final_error_m",
        "mean_error_reduction",
        "confidence_auc",
        "heading_error_deg",
        "build_s",
        "refine_ms_per_query",
        "skipped_frames",
    ] {
        assert!(doc.get(key).is_some(), "eval lacks `{key}`");
    }
    for key in ["mean", "median", "p95"] {
        assert!(doc["final_error_m"][key].is_number());
    }
    assert_eq!(doc["harmful"], 0);
    assert!(doc["mean_error_reduction"].as_f64().unwrap() > 0.8);
    for plot in [
        "eval_error_cdf.png",
        "eval_confidence.png",
        "eval_worst.png",
    ] {
        let img = image::open(tmp.path().join(plot)).unwrap_or_else(|e| panic!("{plot}: {e}"));
        assert!(
            img.width() >= 400 && img.height() >= 200,
            "{plot} is a picture"
        );
    }
}

#[test]
fn calibrate_records_the_map_s_gate_and_refine_refuses_what_it_was_not_calibrated_for() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("map");
    run_ok(&mut build_without_registration(&sample(), &map));
    // `zncc` with the calibrated gate: the shipped model is `paper_sad`'s.
    let zncc = tmp.path().join("zncc.json");
    std::fs::write(&zncc, r#"{"refine": {"score": "zncc"}}"#).unwrap();
    let refine = |params: Option<&Path>| {
        let mut cmd = timtam();
        cmd.arg("refine")
            .arg(&map)
            .arg(sample())
            .arg("--json")
            .arg(tmp.path().join("r.json"));
        if let Some(p) = params {
            cmd.arg("--params").arg(p);
        }
        cmd
    };
    let e = run_err(&mut refine(Some(&zncc)));
    assert!(
        e.contains("`refine.score`") && e.contains("timtam calibrate"),
        "{e}"
    );
    // The map calibrates its own gate for `zncc`; then it refines with it.
    let json = tmp.path().join("gate.json");
    let said = run_ok(
        timtam()
            .arg("calibrate")
            .arg(&map)
            .arg(sample())
            .arg("--params")
            .arg(&zncc)
            .arg("--json")
            .arg(&json),
    );
    assert!(said.contains("pseudo-queries"), "{said}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["format"], "timtam-calibrate/1");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(map.join("map.json")).unwrap()).unwrap();
    let gate = &manifest["gate"];
    assert_eq!(gate, &doc["gate"], "map.json keeps the calibration");
    assert_eq!(gate["score"], "zncc");
    assert!(gate["pseudo_queries"].as_u64().unwrap() >= 40, "{gate}");
    assert!(!gate["reliability"].as_array().unwrap().is_empty());
    assert!(tmp.path().join("gate_reliability.png").is_file());
    run_ok(&mut refine(Some(&zncc)));
    // Another survey (here: its frames.csv's bytes differ) is not the map's: refused.
    let other = tmp.path().join("other");
    copy_dir(&sample(), &other);
    let frames = std::fs::read_to_string(other.join("frames.csv")).unwrap();
    let mut lines: Vec<String> = frames.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[1].split(',').map(String::from).collect();
    cells[1] = format!("{}.0", cells[1]);
    lines[1] = cells.join(",");
    std::fs::write(other.join("frames.csv"), lines.join("\n") + "\n").unwrap();
    let e = run_err(timtam().arg("calibrate").arg(&map).arg(&other));
    assert!(e.contains("not the one the map was built from"), "{e}");
    // The map's gate was calibrated for `zncc`: `paper_sad` is refused now, by name.
    let e = run_err(&mut refine(None));
    assert!(
        e.contains("`refine.score`") && e.contains("map's gate"),
        "{e}"
    );
    // A rebuild with the same parameters keeps the gate; with others it is dropped.
    let with_zncc = tmp.path().join("build-zncc.json");
    std::fs::write(
        &with_zncc,
        r#"{"register": {"neighbours": 0}, "refine": {"score": "zncc"}}"#,
    )
    .unwrap();
    let rebuild = |params: &Path| {
        run_ok(
            timtam()
                .arg("build")
                .arg(sample())
                .arg("--out")
                .arg(&map)
                .arg("--params")
                .arg(params),
        );
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(map.join("map.json")).unwrap()).unwrap();
        m["gate"].clone()
    };
    assert_eq!(&rebuild(&with_zncc), gate);
    assert!(rebuild(no_registration()).is_null());
    run_ok(&mut refine(None));
}

#[test]
fn rssi_and_rssi_fit_write_the_documented_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let fitted = tmp.path().join("fitted.json");
    let report = tmp.path().join("fit-report.json");
    let out = timtam()
        .arg("rssi-fit")
        .arg(sample())
        .arg("--out")
        .arg(&fitted)
        .arg("--json")
        .arg(&report)
        .output()
        .unwrap();
    assert!(out.status.success());
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(printed.contains("global: rssi_d0_dbm"), "{printed}");
    assert!(printed.contains("00:1a:2b:00:00:00"), "{printed}");
    // The fitted parameters are a valid PARAMS.json with per-AP models.
    let params = timtam_core::params::Params::load(&fitted).expect("valid parameters");
    assert!(!params.wifi.per_ap.is_empty());
    assert!(params.wifi.eta > 1.5 && params.wifi.eta < 3.5);
    let fit: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(fit["format"], "timtam-rssi-fit/1");
    assert!(fit["fit"]["global"]["sigma_db"].is_f64());

    let json = tmp.path().join("rssi.json");
    run_ok(
        timtam()
            .arg("rssi")
            .arg(sample())
            .arg("--json")
            .arg(&json)
            .arg("--params")
            .arg(&fitted),
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["format"], "timtam-rssi/1");
    let scans = doc["scans"].as_array().unwrap();
    assert!(scans.len() > 50);
    for s in scans {
        for key in [
            "time_s",
            "known_aps",
            "unknown_aps",
            "available",
            "best_node",
            "gt_node",
            "candidates",
            "log_likelihood",
        ] {
            assert!(s.get(key).is_some(), "scan lacks `{key}`");
        }
        let ll = s["log_likelihood"].as_object().unwrap();
        let candidates = ll.values().filter(|v| v.is_f64()).count() as u64;
        assert_eq!(candidates, s["candidates"].as_u64().unwrap());
        assert_eq!(s["available"], s["best_node"].is_string());
    }
    for key in ["availability", "top1", "top3", "median_error_m"] {
        assert!(doc["summary"][key].is_number(), "summary lacks `{key}`");
    }
    assert!(scans.iter().any(|s| s["unknown_aps"].as_u64().unwrap() > 0));
    assert!(scans.iter().any(|s| s["available"] == false));

    // A survey without a pose graph: a one-line error.
    let bare = tmp.path().join("bare");
    copy_dir(&sample(), &bare);
    std::fs::remove_file(bare.join("nodes.csv")).unwrap();
    std::fs::remove_file(bare.join("edges.csv")).unwrap();
    let err = run_err(timtam().arg("rssi").arg(&bare).arg("--json").arg(&json));
    assert!(err.contains("no pose graph"), "{err}");
}

#[test]
fn eval_with_wifi_coarse_reports_the_two_stage_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval.json");
    run_ok(
        timtam()
            .arg("eval")
            .arg(sample())
            .arg("--json")
            .arg(&out)
            .arg("--coarse")
            .arg("wifi")
            .arg("--params")
            .arg(no_registration()),
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["coarse_mode"], "wifi");
    let t = &doc["two_stage"];
    for key in [
        "queries",
        "wifi_available",
        "availability",
        "success_rate",
        "wifi_coarse_error_m",
    ] {
        assert!(t.get(key).is_some(), "two_stage lacks `{key}`");
    }
    assert!(t["availability"].as_f64().unwrap() > 0.9);
    assert!(t["success_rate"].as_f64().unwrap() > 0.9);
    let results = doc["results"].as_array().unwrap();
    assert!(results.iter().all(|r| r["coarse_source"] == "wifi"));
    assert_eq!(doc["harmful"], 0);
}

#[test]
fn exports_and_imports_for_other_tools() {
    let tmp = tempfile::tempdir().unwrap();
    let rrd = tmp.path().join("sample.rrd");
    let err = run_ok(
        timtam()
            .arg("export-rrd")
            .arg(sample())
            .arg("--out")
            .arg(&rrd)
            .arg("--params")
            .arg(no_registration()),
    );
    let survey = timtam_core::Survey::load(&sample()).unwrap();
    let queries = survey.usable_frames(timtam_core::Role::Query).count();
    let references = survey.usable_frames(timtam_core::Role::Reference).count();
    let nodes = survey.graph.as_ref().map_or(0, |g| g.nodes.len());
    assert!(queries > 10 && references > 100 && nodes > 10);
    assert!(err.contains(&format!("{queries} queries")), "{err}");
    assert!(std::fs::metadata(&rrd).unwrap().len() > 100_000);

    let geojson = tmp.path().join("geojson");
    let err = run_ok(
        timtam()
            .arg("export-geojson")
            .arg(sample())
            .arg("--out")
            .arg(&geojson),
    );
    assert!(err.contains("edges.geojson (41 LineString)"), "{err}");
    for (layer, geometry) in [
        ("anchors", "Point"),
        ("nodes", "Point"),
        ("edges", "LineString"),
        ("access_points", "Point"),
    ] {
        let path = geojson.join(format!("{layer}.geojson"));
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(doc["type"], "FeatureCollection");
        let features = doc["features"].as_array().unwrap();
        assert!(!features.is_empty(), "{layer}");
        assert!(features.iter().all(|f| f["geometry"]["type"] == geometry));
    }

    let g2o = tmp.path().join("g2o");
    run_ok(
        timtam()
            .arg("export-g2o")
            .arg(sample())
            .arg("--out")
            .arg(&g2o),
    );
    let text = std::fs::read_to_string(g2o.join("trajectory.g2o")).unwrap();
    assert_eq!(
        text.lines().filter(|l| l.starts_with("VERTEX_SE2")).count(),
        references
    );
    let ids = std::fs::read_to_string(g2o.join("trajectory_vertices.csv")).unwrap();
    assert_eq!(
        ids.lines().count(),
        references + 1,
        "a header and one row a vertex"
    );
    assert!(g2o.join("pose_graph.g2o").exists());
    let node_ids = std::fs::read_to_string(g2o.join("pose_graph_vertices.csv")).unwrap();
    let mut rows = node_ids.lines();
    assert_eq!(rows.next(), Some("vertex,node_id,z,gallery"));
    let graph = survey.graph.as_ref().unwrap();
    for (i, (row, node)) in rows.zip(&graph.nodes).enumerate() {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells[0], i.to_string());
        assert_eq!(cells[1], node.node_id);
        assert_eq!(cells[2].parse::<f64>().unwrap(), node.position[2]);
    }
    assert_eq!(node_ids.lines().count(), nodes + 1);

    let out = timtam()
        .arg("import-g2o")
        .arg(g2o.join("pose_graph.g2o"))
        .arg("--out")
        .arg(tmp.path().join("imported"))
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("{nodes} vertices")));
    assert!(tmp.path().join("imported/nodes.csv").exists());

    std::fs::write(tmp.path().join("bad.g2o"), "VERTEX_SE2 0 0 0\n").unwrap();
    let err = run_err(timtam().arg("import-g2o").arg(tmp.path().join("bad.g2o")));
    assert!(err.contains("bad.g2o:1:"), "{err}");
    // Another format given by mistake is refused, not read as an empty graph.
    let err = run_err(
        timtam()
            .arg("import-g2o")
            .arg(geojson.join("nodes.geojson")),
    );
    assert!(err.contains("nodes.geojson:1: not a g2o file"), "{err}");
}

#[test]
fn non_finite_or_absurd_numbers_on_the_command_line_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("e.json");
    let cases: [(&[&str], &str); 6] = [
        (
            &["eval", "SURVEY", "--json", "J", "--coarse-axial-m", "nan"],
            "--coarse-axial-m",
        ),
        (
            &[
                "eval",
                "SURVEY",
                "--json",
                "J",
                "--coarse-heading-deg",
                "inf",
            ],
            "--coarse-heading-deg",
        ),
        (
            &["eval", "SURVEY", "--json", "J", "--coarse-traverse-m=-0.2"],
            "--coarse-traverse-m",
        ),
        (
            &[
                "refine",
                "MAP",
                "SURVEY",
                "--json",
                "J",
                "--coarse-axial-m",
                "NaN",
            ],
            "--coarse-axial-m",
        ),
        (
            &["simulate", "OUT", "--texture-m-per-px", "0"],
            "--texture-m-per-px",
        ),
        (
            &["simulate", "OUT", "--ref-spacing-m", "inf"],
            "--ref-spacing-m",
        ),
    ];
    for (args, flag) in cases {
        let args: Vec<std::ffi::OsString> = args
            .iter()
            .map(|a| match *a {
                "SURVEY" => sample().into_os_string(),
                "MAP" | "OUT" => tmp.path().join("out").into_os_string(),
                "J" => json.clone().into_os_string(),
                other => other.into(),
            })
            .collect();
        let out = timtam().args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains(flag) && stderr.contains("must be a number"),
            "{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    assert!(
        !json.exists() && !tmp.path().join("out").exists(),
        "nothing written"
    );
}

/// Asserts that no staging or old copy of the folder `dir` is left beside it.
fn assert_no_staging_beside(dir: &Path) {
    let prefix = format!(".{}.", dir.file_name().unwrap().to_string_lossy());
    let leftovers: Vec<String> = std::fs::read_dir(dir.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Every file below `root` (relative path, bytes), `map.json` without its timing.
fn map_tree(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path.strip_prefix(root).unwrap().display().to_string();
            let mut bytes = std::fs::read(&path).unwrap();
            if rel == "map.json" {
                let mut doc: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
                doc["build"]["build_s"] = serde_json::Value::Null;
                if doc["build"]["registration"].is_object() {
                    doc["build"]["registration"]["seconds"] = serde_json::Value::Null;
                    doc["build"]["registration"]["ms_per_pair"] = serde_json::Value::Null;
                }
                bytes = doc.to_string().into_bytes();
            }
            out.push((rel, bytes));
        }
    }
    out.sort();
    out
}

#[test]
fn a_rebuild_killed_at_any_moment_leaves_the_previous_map_or_the_new_one_whole() {
    let tmp = tempfile::tempdir().unwrap();
    // Two maps of the sample that differ in every layer: the default tolerance, and 20.
    // Without registration: the kills are spread over a build's stages and its writing,
    // and a build registering frame pairs would only make each of the 24 longer.
    let params = [tmp.path().join("a.json"), tmp.path().join("b.json")];
    std::fs::write(&params[0], r#"{"register": {"neighbours": 0}}"#).unwrap();
    std::fs::write(
        &params[1],
        r#"{"mosaic": {"tau": 20}, "register": {"neighbours": 0}}"#,
    )
    .unwrap();
    let map = tmp.path().join("map");
    let build = |which: usize| {
        let mut cmd = timtam();
        cmd.arg("build")
            .arg(sample())
            .arg("--out")
            .arg(&map)
            .arg("--params")
            .arg(&params[which]);
        cmd
    };
    let mut expected = Vec::new();
    let started = std::time::Instant::now();
    for which in 0..2 {
        run_ok(&mut build(which));
        expected.push(map_tree(&map));
    }
    // Kills spread over the whole of a build, its writing included.
    let step_ms = (started.elapsed().as_millis() as u64 / 2 / 20).max(20);
    assert_ne!(expected[0], expected[1]);
    // A file of the user's beside the map survives every rebuild.
    std::fs::write(map.join("notes.txt"), b"surveyed 2026-12-14").unwrap();
    let notes = ("notes.txt".to_string(), b"surveyed 2026-12-14".to_vec());
    for e in expected.iter_mut() {
        e.push(notes.clone());
        e.sort();
    }
    let mut current = 1;
    let (mut kept, mut replaced) = (0, 0);
    for k in 0..24u64 {
        let next = 1 - current;
        let mut child = build(next)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(k * step_ms));
        // SIGKILL: no chance to clean up.
        let _ = child.kill();
        child.wait().unwrap();
        let now = map_tree(&map);
        if now == expected[current] {
            kept += 1;
        } else {
            assert!(
                now == expected[next],
                "killed after {} ms: the map folder is neither the previous map nor the new one",
                k * step_ms
            );
            replaced += 1;
            current = next;
        }
    }
    println!("{kept} kills left the previous map, {replaced} the new one");
    assert!(kept > 0, "some kills came before the commit");
    // The next build runs to the end and removes what the killed ones left beside it.
    run_ok(&mut build(0));
    assert_eq!(map_tree(&map), expected[0]);
    assert_no_staging_beside(&map);
}

#[test]
fn a_simulation_killed_over_a_survey_leaves_that_survey_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("survey");
    let simulate = |seed: &str| {
        let mut cmd = timtam();
        cmd.args(["simulate", "--length-m", "20", "--seed", seed])
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        cmd
    };
    run_ok(&mut simulate("3"));
    std::fs::write(out.join("README.txt"), b"ours").unwrap();
    let before = map_tree(&out);
    for delay_ms in [50u64, 400, 1500] {
        let mut child = simulate("4").spawn().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = child.kill();
        child.wait().unwrap();
        assert!(
            map_tree(&out) == before,
            "killed after {delay_ms} ms: the survey changed"
        );
    }
    // A simulation that runs to the end replaces it, keeping the user's file.
    run_ok(&mut simulate("4"));
    let after = map_tree(&out);
    assert_ne!(after, before);
    assert_eq!(std::fs::read(out.join("README.txt")).unwrap(), b"ours");
    assert!(timtam_core::Survey::load(&out).is_ok());
    assert_no_staging_beside(&out);
}

#[test]
fn a_build_that_fails_late_leaves_the_previous_map_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("map");
    copy_dir(&sample_map().0, &map);
    let before = map_tree(&map);
    // A level name too long for a folder: the build fails while writing the layers,
    // after the mosaic is built.
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    let frames = std::fs::read_to_string(survey.join("frames.csv")).unwrap();
    std::fs::write(
        survey.join("frames.csv"),
        frames.replace(",L1,", &format!(",{},", "L".repeat(300))),
    )
    .unwrap();
    let err = run_err(&mut build_without_registration(&survey, &map));
    assert!(
        err.contains("name too long") || err.contains("File name"),
        "{err}"
    );
    assert!(map_tree(&map) == before, "the previous map changed");
    assert_no_staging_beside(&map);
}

#[test]
fn an_os_error_is_said_once() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-survey");
    for args in [
        vec![
            "build".into(),
            missing.clone().into_os_string(),
            "--out".into(),
            tmp.path().join("m").into_os_string(),
        ],
        vec![
            "refine".into(),
            missing.clone().into_os_string(),
            sample().into_os_string(),
            "--json".into(),
            tmp.path().join("r.json").into_os_string(),
        ],
    ] {
        let args: Vec<std::ffi::OsString> = args;
        let err = run_err(timtam().args(&args));
        assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
        assert!(err.contains("no-such-survey"), "{err}");
    }
}

/// A copy of the sample survey with one cell of `file` changed: the row whose first
/// cell is `row_id`, the column `column`, to `edit(old value)`.
fn sample_with_cell(
    dir: &Path,
    file: &str,
    row_id: &str,
    column: &str,
    edit: &dyn Fn(&str) -> String,
) -> PathBuf {
    copy_dir(&sample(), dir);
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = header.iter().position(|c| *c == column).unwrap();
    let row = lines
        .iter()
        .position(|l| l.split(',').next() == Some(row_id))
        .unwrap();
    let mut cells: Vec<String> = lines[row].split(',').map(String::from).collect();
    cells[col] = edit(&cells[col]);
    lines[row] = cells.join(",");
    std::fs::write(dir.join(file), lines.join("\n") + "\n").unwrap();
    dir.to_path_buf()
}

#[test]
fn an_absurd_coordinate_is_refused_by_file_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    for (file, row, column, line) in [
        ("anchors.csv", "r00054", "x", 3),
        ("frames.csv", "r00020", "x", 22),
        ("frames.csv", "r00020", "odom_y", 22),
    ] {
        let survey = sample_with_cell(&tmp.path().join(column), file, row, column, &|_| {
            "1e12".into()
        });
        let out = tmp.path().join("map");
        let err = run_err(timtam().arg("build").arg(&survey).arg("--out").arg(&out));
        assert!(
            err.contains(&format!("{file}:{line}")) && err.contains(&format!("`{column}`")),
            "{err}"
        );
        assert!(
            err.contains("outside the plausible range of a coordinate"),
            "{err}"
        );
        assert!(!out.exists(), "nothing written");
        std::fs::remove_dir_all(&survey).unwrap();
    }
}

#[test]
fn an_outlying_pose_or_anchor_is_reported_and_left_out() {
    let tmp = tempfile::tempdir().unwrap();
    // One frame's odometry 10 000 km off: that frame is an outlier.
    let survey = sample_with_cell(
        &tmp.path().join("far-odometry"),
        "frames.csv",
        "r00010",
        "odom_x",
        &|_| "1e7".into(),
    );
    let map = tmp.path().join("map");
    let build = |survey: &Path| run_ok(&mut build_without_registration(survey, &map));
    let stderr = build(&survey);
    assert!(
        stderr.contains("skipped frame r00010: odometry outlier"),
        "{stderr}"
    );
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(map.join("map.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames_used"], 110);
    assert_eq!(manifest["frames_skipped"][0]["frame_id"], "r00010");
    // An anchor 1 km from where odometry and the other anchors put it is left out.
    let survey = sample_with_cell(
        &tmp.path().join("far-anchor"),
        "anchors.csv",
        "r00054",
        "x",
        &|x| format!("{}", x.parse::<f64>().unwrap() + 1000.0),
    );
    let stderr = build(&survey);
    assert!(
        stderr.contains("warning: anchor `r00054`: disagrees with odometry")
            && stderr.contains("left out as an outlier"),
        "{stderr}"
    );
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(map.join("map.json")).unwrap()).unwrap();
    // Six anchors: five in anchors.csv, one surveyed in frames.csv.
    assert_eq!(manifest["build"]["anchors_used"], 5);
    assert!(
        manifest["build"]["pose_warnings"][0]
            .as_str()
            .unwrap()
            .contains("r00054")
    );
    // The level stays the size of the tunnel, not a kilometre wide.
    assert!(manifest["levels"][0]["width"].as_u64().unwrap() < 4000);
}

#[test]
fn a_build_with_registration_reports_every_edge() {
    // The default parameters register each frame with its next two.
    let (map, stderr) = sample_map();
    assert!(stderr.contains("frame pairs registered"), "{stderr}");
    assert!(
        stderr.contains("reference poses against ground truth"),
        "{stderr}"
    );
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(map.join("map.json")).unwrap()).unwrap();
    let registration = &manifest["build"]["registration"];
    assert!(
        registration["edges"].as_u64().unwrap() > 150,
        "{registration}"
    );
    let error = &manifest["build"]["reference_pose_error_m"];
    assert!(error["rms"].as_f64().unwrap() < 0.02, "{error}");
    let graph = std::fs::read_to_string(map.join("pose_graph.csv")).unwrap();
    let mut lines = graph.lines();
    assert_eq!(
        lines.next(),
        Some(
            "kind,from,to,residual_mm,residual_deg,normalised,weight,sigma_mm,sigma_deg,disagrees"
        )
    );
    let kinds: Vec<&str> = lines.filter_map(|l| l.split(',').next()).collect();
    assert!(kinds.contains(&"odometry") && kinds.contains(&"registration"));
}

#[test]
fn an_evaluation_without_queries_says_none() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    let frames = std::fs::read_to_string(survey.join("frames.csv")).unwrap();
    let kept: Vec<&str> = frames.lines().filter(|l| !l.contains(",query,")).collect();
    std::fs::write(survey.join("frames.csv"), kept.join("\n") + "\n").unwrap();
    let json = tmp.path().join("e.json");
    let stderr = run_ok(
        timtam()
            .arg("eval")
            .arg(&survey)
            .arg("--json")
            .arg(&json)
            .arg("--params")
            .arg(no_registration()),
    );
    assert!(
        stderr.contains("0 queries: mean error coarse none, final none (reduction none)"),
        "{stderr}"
    );
    // The reference frames have ground truth: their poses' error is reported.
    assert!(
        stderr.contains("reference poses against ground truth"),
        "{stderr}"
    );
    assert!(!stderr.contains("NaN"), "{stderr}");
    let text = std::fs::read_to_string(&json).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in [
        "coarse_error_m",
        "final_error_m",
        "mean_error_reduction",
        "confidence_auc",
    ] {
        assert_eq!(doc[key], "none", "{key}");
    }
    assert!(!text.contains("null") && !text.contains("NaN"));
}

#[test]
fn a_level_too_large_is_refused_before_anything_is_allocated() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("map");
    let err = run_err(
        build_without_registration(&sample(), &out).args(["--max-level-pixels", "1000000"]),
    );
    assert!(
        err.contains("would span") && err.contains("over the limit") && err.contains("r000"),
        "{err}"
    );
    assert!(err.contains("--max-level-pixels"), "{err}");
    assert!(!out.exists(), "nothing written");
    // The limit is checked too: an absurd one is refused by name.
    let err = run_err(
        timtam()
            .arg("build")
            .arg(sample())
            .arg("--out")
            .arg(tmp.path().join("m"))
            .args(["--max-level-pixels", "10"]),
    );
    assert!(err.contains("--max-level-pixels"), "{err}");
}

#[test]
fn import_bag_lists_topics_imports_and_names_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let survey = timtam_core::Survey::load(&sample()).unwrap();
    let bag = dir.path().join("run.mcap");
    timtam_core::bag::fixture::write_mcap(&survey, timtam_core::Role::Reference, &bag).unwrap();
    let out = timtam()
        .args(["import-bag", "--list"])
        .arg(&bag)
        .output()
        .unwrap();
    assert!(out.status.success());
    let listing = String::from_utf8_lossy(&out.stdout);
    assert!(
        listing.contains("/camera/image/compressed  sensor_msgs/msg/CompressedImage       111"),
        "{listing}"
    );
    assert!(listing.contains("/tf_static"), "{listing}");
    let imported = dir.path().join("survey");
    let report = dir.path().join("report.json");
    let out = timtam()
        .arg("import-bag")
        .arg(&bag)
        .arg("--out")
        .arg(&imported)
        .args([
            "--ceiling-distance-m",
            "2.5",
            "--gt-topic",
            "/ground_truth",
            "--role",
            "query",
            "--json",
        ])
        .arg(&report)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    assert!(
        line.contains("frames from 111 images") && line.contains("MB/s"),
        "{line}"
    );
    let loaded = timtam_core::Survey::load(&imported).unwrap();
    assert!(
        loaded
            .frames
            .iter()
            .all(|f| f.role == timtam_core::Role::Query && f.gt.is_some())
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(json["frames"], loaded.frames.len());
    assert_eq!(json["image_topic"], "/camera/image/compressed");
    // Without the ceiling distance (clap's usage message), and with a topic that is
    // not there (one line).
    let out = timtam()
        .arg("import-bag")
        .arg(&bag)
        .arg("--out")
        .arg(&imported)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--ceiling-distance-m"));
    let err = run_err(
        timtam()
            .arg("import-bag")
            .arg(&bag)
            .arg("--out")
            .arg(&imported)
            .args(["--ceiling-distance-m", "2.5", "--odom-topic", "/wheel"]),
    );
    assert!(
        err.contains("--odom-topic /wheel: the bag has no such topic"),
        "{err}"
    );
}

#[test]
fn info_says_what_a_map_was_built_from_and_whether_the_survey_changed() {
    let dir = tempfile::tempdir().unwrap();
    let survey = dir.path().join("survey");
    copy_dir(&sample(), &survey);
    std::fs::write(
        survey.join("exclusions.csv"),
        "frame_id,reason\nr00003,blurred\n",
    )
    .unwrap();
    let map = dir.path().join("map");
    let params = dir.path().join("params.json");
    std::fs::write(&params, r#"{"register": {"neighbours": 0}}"#).unwrap();
    run_ok(
        timtam()
            .arg("build")
            .arg(&survey)
            .arg("--out")
            .arg(&map)
            .arg("--params")
            .arg(&params),
    );
    let out = timtam().arg("info").arg(&map).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("1 exclusions, 0 masks") && text.contains("unchanged since the build"),
        "{text}"
    );
    assert!(
        text.contains("frames.csv") && text.contains(env!("CARGO_PKG_VERSION")),
        "{text}"
    );
    std::fs::remove_file(survey.join("exclusions.csv")).unwrap();
    let text = String::from_utf8_lossy(&timtam().arg("info").arg(&map).output().unwrap().stdout)
        .to_string();
    assert!(
        text.contains("CHANGED since the build: exclusions.csv"),
        "{text}"
    );
    let err = run_err(timtam().arg("info").arg(dir.path()));
    assert!(err.contains("map.json"), "{err}");
}

/// Every subcommand and every argument, down the whole tree, says what it is for.
#[test]
fn every_command_and_argument_has_help_text() {
    fn walk(command: &clap::Command, path: &str, missing: &mut Vec<String>) {
        let path = format!("{path} {}", command.get_name());
        if command.get_about().is_none() && path != " timtam" {
            missing.push(format!("{path}: no about"));
        }
        for arg in command.get_arguments() {
            let id = arg.get_id().as_str();
            if id == "help" || id == "version" {
                continue;
            }
            if arg.get_help().is_none() && arg.get_long_help().is_none() {
                missing.push(format!("{path} <{id}>"));
            }
        }
        for sub in command.get_subcommands() {
            if sub.get_name() != "help" {
                walk(sub, &path, missing);
            }
        }
    }
    let mut missing = Vec::new();
    walk(&timtam_studio::cli::command(), "", &mut missing);
    assert!(missing.is_empty(), "no help text:\n{}", missing.join("\n"));
}

#[test]
fn export_geotiff_writes_each_level_s_layers_and_refuses_a_folder_without_a_map() {
    let tmp = tempfile::tempdir().unwrap();
    let (map, _) = sample_map();
    let gis = tmp.path().join("gis");
    let stdout = run_stdout(
        timtam()
            .arg("export-geotiff")
            .arg(map)
            .arg("--out")
            .arg(&gis),
    );
    assert!(stdout.contains("4 GeoTIFF layers"), "{stdout}");
    for level in ["L1", "L2"] {
        for layer in ["mosaic.tif", "weight.tif"] {
            let bytes = std::fs::read(gis.join(level).join(layer)).unwrap();
            assert_eq!(
                &bytes[..4],
                b"II*\0",
                "{level}/{layer} is a little-endian TIFF"
            );
        }
    }
    // No partial file is left beside them.
    assert!(!gis.join("L1").join("mosaic.tif.partial").exists());
    let err = run_err(timtam().arg("export-geotiff").arg(tmp.path()));
    assert!(err.contains("map.json"), "{err}");
}

#[test]
fn build_of_several_runs_writes_runs_changes_and_the_change_layer() {
    let tmp = tempfile::tempdir().unwrap();
    let again = tmp.path().join("again");
    copy_dir(&sample(), &again);
    let map = tmp.path().join("map");
    // Bad initial poses are refused before anything is built, each saying why.
    for (pose, says) in [
        ("3:r00000:1,2,3", "RUN must be 1 to 2"),
        ("2:nope:1,2,3", "has no frame `nope`"),
        ("2:r00000:1,2", "three numbers"),
        ("2:r00000", "RUN:FRAME:X,Y,THETA"),
    ] {
        let err = run_err(
            timtam()
                .arg("build")
                .arg(sample())
                .arg(&again)
                .arg("--out")
                .arg(&map)
                .args(["--initial-pose", pose]),
        );
        assert!(err.contains(says), "{pose}: {err}");
        assert!(!map.join("map.json").exists());
    }
    let out = timtam()
        .arg("build")
        .arg(sample())
        .arg(&again)
        .arg("--out")
        .arg(&map)
        .arg("--params")
        .arg(no_registration())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // Both runs have anchors: each is placed by its own, and they show the same ceiling.
    assert!(stderr.contains("run 2 ("), "{stderr}");
    assert!(stderr.contains("2 runs (2 placed)"), "{stderr}");
    assert!(stderr.contains("0 changes"), "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(map.join("map.json")).unwrap()).unwrap();
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for run in runs {
        assert_eq!(run["placed"], true);
        assert_eq!(run["registered"], false);
        assert!(run["anchors"]["manual"].as_u64().unwrap() > 0);
        assert_eq!(run["anchors"]["automatic"], 0);
    }
    assert!(runs[1]["overlap_m2"].as_f64().unwrap() > 10.0);
    assert_eq!(json["changes"], serde_json::json!([]));
    for level in json["levels"].as_array().unwrap() {
        let change = level["layers"]["change"].as_str().unwrap();
        assert!(map.join(change).exists() && map.join(change.replace(".png", ".pgw")).exists());
    }
    let poses = std::fs::read_to_string(map.join("reference_poses.csv")).unwrap();
    assert!(poses.starts_with("frame_id,x,y,theta,run\n"));
    assert!(poses.lines().any(|l| l.ends_with(",0")) && poses.lines().any(|l| l.ends_with(",1")));
}

#[test]
fn bench_build_with_registration_registers_the_drive_and_says_how_long() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let stdout = run_stdout(timtam().args([
        "bench",
        "build",
        "--length-m",
        "6",
        "--distinct-frames",
        "6",
        "--registration",
        "--json",
        json.to_str().unwrap(),
    ]));
    assert!(stdout.contains("registered, register_s"), "{stdout}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let run = &doc["runs"][0];
    // 12 frames cycling through 6 rendered ones: each to its next two within a cycle.
    assert_eq!(run["frames"], 12);
    assert_eq!(run["pairs"], 18, "{run}");
    assert_eq!(run["registered"], run["pairs"], "{run}");
    assert!(run["register_s"].as_f64().unwrap() < run["build_s"].as_f64().unwrap());
}
