//! The mine plan and grid from the command line (`control.csv`, `plan.dxf`,
//! `plan-check`, `export-dxf`, `--grid`), checked against the ecosystem's own tools:
//! `scripts/plan_peer.py` writes the plan with ezdxf, fits the grid with NumPy,
//! measures with shapely and reads timtam's DXF back with ezdxf.

use super::{build_without_registration, copy_dir, run_err, run_ok, run_stdout, sample, timtam};
use std::path::{Path, PathBuf};

fn peer_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/plan_peer.py")
}

/// Runs `plan_peer.py ARGS`; `None` where ezdxf, NumPy or shapely is missing, which
/// fails the test under CI (`CI=true`, where `.ci/run` installs them).
fn peer(args: &[&Path]) -> Option<serde_json::Value> {
    let present = std::process::Command::new("python3")
        .args(["-c", "import ezdxf, numpy, shapely"])
        .status()
        .is_ok_and(|s| s.success());
    if !present {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "ezdxf, numpy or shapely is not installed: CI must run the plan checks"
        );
        eprintln!("skipped: ezdxf, numpy or shapely is not installed");
        return None;
    }
    let out = std::process::Command::new("python3")
        .arg(peer_script())
        .args(args)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "plan_peer.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("plan_peer.py prints JSON"))
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn the_plan_check_agrees_with_numpy_and_shapely_and_ezdxf_reads_the_exported_drawing() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    let Some(_) = peer(&[Path::new("make"), &survey]) else {
        return;
    };
    let map = tmp.path().join("map");
    let stderr = run_ok(&mut build_without_registration(&survey, &map));
    assert!(
        stderr.contains("grid: scale") && stderr.contains("CP3"),
        "{stderr}"
    );
    let info = run_stdout(timtam().arg("info").arg(&map));
    assert!(
        info.contains("mine grid: scale") && info.contains("5 control points"),
        "{info}"
    );
    let manifest = read_json(&map.join("map.json"));
    let grid = &manifest["grid"];
    assert_eq!(grid["control"].as_array().map(Vec::len), Some(5), "{grid}");

    let json = tmp.path().join("check.json");
    let stdout = run_stdout(
        timtam()
            .arg("plan-check")
            .arg(&map)
            .arg("--json")
            .arg(&json),
    );
    assert!(stdout.contains("RMSE"), "{stdout}");
    let check = read_json(&json);
    assert_eq!(check["format"], "timtam-plan-check/1");
    assert!(tmp.path().join("check_offset.png").is_file());
    let independent = peer(&[Path::new("check"), &map, &survey]).unwrap();

    // The grid: the same similarity, the same residuals.
    assert!((f(&check["grid"]["scale"]) - f(&independent["scale"])).abs() < 1e-9);
    assert!((f(&check["grid"]["rotation_rad"]) - f(&independent["rotation_rad"])).abs() < 1e-9);
    for c in check["grid"]["control"].as_array().unwrap() {
        let id = c["point_id"].as_str().unwrap();
        assert!(
            (f(&c["residual_m"]) - f(&independent["control"][id])).abs() < 1e-6,
            "{id}"
        );
    }
    // The trajectory against the centrelines: within 1 mm of shapely's distances.
    let t = &check["trajectory"];
    assert_eq!(t["frames"], independent["frames"]);
    assert!(
        (f(&t["rmse_m"]) - f(&independent["rmse_m"])).abs() < 1e-3,
        "{t} {independent}"
    );
    assert!((f(&t["max_abs_offset_m"]) - f(&independent["max_abs_offset_m"])).abs() < 1e-3);
    // The plan's centrelines are off the true route by a 0.12 m wave: the offsets
    // see it (an RMSE near 0.085 m on straight stretches), not a plan in the wrong place.
    assert!(f(&t["rmse_m"]) > 0.05 && f(&t["rmse_m"]) < 0.5, "{t}");
    for level in check["levels"].as_array().unwrap() {
        let name = level["level"].as_str().unwrap();
        assert_eq!(level["frames"], independent["levels"][name]["frames"]);
        assert!((f(&level["rmse_m"]) - f(&independent["levels"][name]["rmse_m"])).abs() < 1e-3);
        // galleries.csv: the widest of the sample's galleries is 5.5 m.
        assert!((f(&level["half_width_m"]) - 2.75).abs() < 1e-9, "{level}");
    }
    let plan = &check["plan"];
    assert_eq!(plan["read"]["INSERT"], 2, "{plan}");
    assert_eq!(plan["read"]["ARC"], 2);
    assert_eq!(plan["skipped"]["TEXT"], 1);
    assert_eq!(plan["skipped"]["MTEXT"], 1);
    assert!(
        plan["empty_layers"]
            .as_array()
            .unwrap()
            .iter()
            .any(|l| l == "EMPTY_LAYER")
    );
    // With the applied queries of a refinement.
    let refined = tmp.path().join("refine.json");
    run_ok(
        timtam()
            .arg("refine")
            .arg(&map)
            .arg(&survey)
            .arg("--json")
            .arg(&refined),
    );
    let applied = read_json(&refined)["results"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["applied"] == true)
        .count();
    assert!(applied > 10);
    let with_queries = tmp.path().join("with-queries.json");
    run_stdout(
        timtam()
            .arg("plan-check")
            .arg(&map)
            .arg("--json")
            .arg(&with_queries)
            .arg("--results")
            .arg(&refined),
    );
    let q = &read_json(&with_queries)["queries"];
    assert_eq!(q["frames"], applied, "{q}");
    // The queries drive the same galleries: offsets of the same order as the route's.
    assert!(f(&q["rmse_m"]) > 0.01 && f(&q["rmse_m"]) < 1.0, "{q}");
    // A gallery half-width below the wave's: the route leaves the plan in stretches.
    let narrow = tmp.path().join("narrow.json");
    run_stdout(
        timtam()
            .arg("plan-check")
            .arg(&map)
            .arg("--json")
            .arg(&narrow)
            .args(["--half-width-m", "0.1"]),
    );
    let narrow = read_json(&narrow);
    let stretches = narrow["off_plan"].as_array().unwrap();
    assert!(stretches.len() >= 3, "{stretches:?}");
    for s in stretches {
        assert!(f(&s["max_abs_offset_m"]) > 0.1 && s["frames"].as_u64().unwrap() >= 1);
    }

    // export-dxf --grid, read back by ezdxf: the vertices on the reference poses in the
    // grid NumPy fits, within 1 mm.
    let dxf = tmp.path().join("map.dxf");
    run_ok(
        timtam()
            .arg("export-dxf")
            .arg(&map)
            .arg("--out")
            .arg(&dxf)
            .arg("--grid"),
    );
    let back = peer(&[Path::new("readback"), &dxf, &map, &survey]).unwrap();
    assert_eq!(back["dxfversion"], "AC1027");
    assert_eq!(back["audit_errors"], 0, "{back}");
    for layer in [
        "TIMTAM_TRAJECTORY",
        "TIMTAM_ANCHORS",
        "TIMTAM_MARKERS",
        "TIMTAM_CHANGES",
        "TIMTAM_EXTENT",
    ] {
        assert!(
            back["layers"]
                .as_array()
                .unwrap()
                .iter()
                .any(|l| l == layer),
            "{layer}"
        );
    }
    assert_eq!(back["trajectories"], 2, "one per run and level: {back}");
    assert_eq!(back["vertices"], back["poses"]);
    assert!(f(&back["max_vertex_error_m"]) < 1e-3, "{back}");
    let anchors = timtam_core::Survey::load(&survey)
        .unwrap()
        .all_anchors()
        .len();
    assert_eq!(back["points"]["TIMTAM_ANCHORS"], anchors, "{back}");
    assert!(
        !back["closed"]["TIMTAM_EXTENT"]
            .as_array()
            .unwrap()
            .is_empty()
    );

    // GeoJSON and GeoTIFF in the grid.
    let geojson = tmp.path().join("geojson");
    run_ok(
        timtam()
            .arg("export-geojson")
            .arg(&survey)
            .arg("--out")
            .arg(&geojson)
            .arg("--grid"),
    );
    let anchors = read_json(&geojson.join("anchors.geojson"));
    let first = &anchors["features"][0]["geometry"]["coordinates"];
    assert!(
        f(&first[1]) > 7_000_000.0 && f(&first[0]) > 478_000.0,
        "{first}"
    );
    let tif = tmp.path().join("tif");
    run_ok(
        timtam()
            .arg("export-geotiff")
            .arg(&map)
            .arg("--out")
            .arg(&tif)
            .arg("--grid"),
    );
    let tfw = std::fs::read_to_string(tif.join("L1/mosaic.tfw")).unwrap();
    let tfw: Vec<f64> = tfw.lines().map(|l| l.parse().unwrap()).collect();
    let level = &manifest["levels"][0];
    let (r, x_min, y_max) = (
        f(&level["resolution_m"]),
        f(&level["x_min"]),
        f(&level["y_max"]),
    );
    let (s, rot) = (f(&grid["scale"]), f(&grid["rotation_rad"]));
    let (x, y) = (x_min + r / 2.0, y_max - r / 2.0);
    let e = s * (rot.cos() * x - rot.sin() * y) + f(&grid["e0"]);
    let n = s * (rot.sin() * x + rot.cos() * y) + f(&grid["n0"]);
    assert!(
        (tfw[4] - e).abs() < 1e-6 && (tfw[5] - n).abs() < 1e-6,
        "{tfw:?}"
    );
    assert!(
        (tfw[0] - s * r * rot.cos()).abs() < 1e-12 && (tfw[1] - s * r * rot.sin()).abs() < 1e-12
    );
}

#[test]
fn bad_control_points_and_plans_are_named_and_a_map_without_a_grid_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = tmp.path().join("survey");
    copy_dir(&sample(), &survey);
    let map = tmp.path().join("map");
    for (rows, what) in [
        ("A,1,0,500000,7000000\n", "at least 2"),
        (
            "A,1,0,500000,7000000\nB,9,0,500008,north\n",
            "control.csv:3",
        ),
        ("A,1,0,500000,7000000\nA,9,0,500008,7000000\n", "twice"),
        (
            "A,1,0,500000,7000000\nB,1,0,500008,7000000\n",
            "same survey position",
        ),
        (
            "A,1,0,500000,7000000\nB,1.2,0.1,500000.2,7000000.1\n",
            "too close together",
        ),
        // Feet: 8 m in the survey, 26.25 in the grid.
        ("A,1,0,500000,7000000\nB,9,0,500026.25,7000000\n", "scale"),
    ] {
        std::fs::write(
            survey.join("control.csv"),
            format!("point_id,x,y,grid_e,grid_n\n{rows}"),
        )
        .unwrap();
        let e = run_err(&mut build_without_registration(&survey, &map));
        assert!(e.contains("control.csv") && e.contains(what), "{rows}: {e}");
    }
    std::fs::remove_file(survey.join("control.csv")).unwrap();
    run_ok(&mut build_without_registration(&survey, &map));
    // A control.csv added after the build: the map's grid is stale, and info says so.
    std::fs::write(
        survey.join("control.csv"),
        "point_id,x,y,grid_e,grid_n\nA,1,0,500000,7000000\nB,9,0,500008,7000000\n",
    )
    .unwrap();
    let info = run_stdout(timtam().arg("info").arg(&map));
    assert!(
        info.contains("mine grid: none") && info.contains("CHANGED since the build: control.csv"),
        "{info}"
    );
    std::fs::remove_file(survey.join("control.csv")).unwrap();
    let e = run_err(
        timtam()
            .arg("export-dxf")
            .arg(&map)
            .arg("--out")
            .arg(tmp.path().join("x.dxf"))
            .arg("--grid"),
    );
    assert!(e.contains("--grid") && e.contains("control.csv"), "{e}");
    let json = tmp.path().join("check.json");
    let e = run_err(
        timtam()
            .arg("plan-check")
            .arg(&map)
            .arg("--json")
            .arg(&json),
    );
    assert!(e.contains("plan.dxf") && e.contains("--plan"), "{e}");
    let binary = tmp.path().join("binary.dxf");
    std::fs::write(&binary, b"AutoCAD Binary DXF\r\n\x1a\x00\x01\x02").unwrap();
    let e = run_err(
        timtam()
            .arg("plan-check")
            .arg(&map)
            .arg("--json")
            .arg(&json)
            .arg("--plan")
            .arg(&binary),
    );
    assert!(e.contains("binary.dxf") && e.contains("ASCII"), "{e}");
    // A truncated plan in the survey's frame: what it holds is read, the cut is said.
    let cut = tmp.path().join("cut.dxf");
    std::fs::write(
        &cut,
        "0\nSECTION\n2\nENTITIES\n0\nLINE\n8\nCL\n10\n0\n20\n0.4\n11\n40\n21\n0.4\n0\nLINE\n8\nCL\n10\n0\n",
    )
    .unwrap();
    let out = timtam()
        .arg("plan-check")
        .arg(&map)
        .arg("--json")
        .arg(&json)
        .arg("--plan")
        .arg(&cut)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("truncated") && stderr.contains("grid: none"),
        "{stderr}"
    );
    let check = read_json(&json);
    assert!(check["grid"].is_null());
    assert!(f(&check["levels"][0]["rmse_m"]) > 0.0);
}
