//! Every kind of bad survey input is its own, clear error or skipped-frame report.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use timtam_core::survey::{ImageCheck, Survey};

const MANIFEST: &str = r#"{"format": "timtam-survey/1", "name": "t", "cameras": [
  {"id": "cam_m", "width": 8, "height": 6, "model": "pinhole",
   "fx": 4.0, "fy": 4.0, "cx": 4.0, "cy": 3.0, "distortion": [],
   "mount": {"x": 0.0, "y": 0.0, "theta": 0.0}, "ceiling_distance_m": 2.5}]}"#;

const FRAMES: &str = "frame_id,time_s,camera,image,role,odom_x,odom_y,odom_theta\n\
a,0,cam_m,images/a.png,reference,0,0,0\n\
b,1,cam_m,images/b.png,reference,1,0,0\n\
c,2,cam_m,images/c.png,query,2,0,0\n";

fn write_png(path: &Path, w: u32, h: u32) {
    timtam_core::imageio::save_png_u8(path, w, h, &vec![100u8; (w * h) as usize]).expect("png");
}

fn survey_dir(frames: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("survey.json"), MANIFEST).expect("write");
    std::fs::write(dir.path().join("frames.csv"), frames).expect("write");
    std::fs::create_dir_all(dir.path().join("images")).expect("mkdir");
    for n in ["a", "b", "c"] {
        write_png(&dir.path().join(format!("images/{n}.png")), 8, 6);
    }
    dir
}

fn load_err(frames: &str) -> String {
    let dir = survey_dir(frames);
    let e = Survey::load(dir.path()).expect_err("must fail").to_string();
    let prefix = dir.path().display().to_string();
    e.replace(&prefix, "SURVEY")
}

#[test]
fn clean_survey_loads() {
    let dir = survey_dir(FRAMES);
    let s = Survey::load(dir.path()).expect("loads");
    assert_eq!(s.frames.len(), 3);
    assert!(s.warnings.is_empty() && s.skipped.is_empty());
    assert_eq!(s.frames[1].odom.map(|p| p.x), Some(1.0));
}

#[test]
fn duplicate_frame_id() {
    let e = load_err(&FRAMES.replace("b,1,", "a,1,"));
    assert_eq!(
        e,
        "SURVEY/frames.csv:3: `frame_id`: duplicate frame_id `a` (first on line 2)"
    );
}

#[test]
fn unknown_camera() {
    let e = load_err(&FRAMES.replace("b,1,cam_m", "b,1,cam_x"));
    assert_eq!(
        e,
        "SURVEY/frames.csv:3: `camera`: unknown camera `cam_x` (survey.json has: cam_m)"
    );
}

#[test]
fn non_finite_number() {
    let e = load_err(&FRAMES.replace("2,0,0\n", "NaN,0,0\n"));
    assert_eq!(
        e,
        "SURVEY/frames.csv:4: `odom_x`: `NaN` is not a finite number"
    );
    let e = load_err(&FRAMES.replace("b,1,", "b,inf,"));
    assert_eq!(
        e,
        "SURVEY/frames.csv:3: `time_s`: `inf` is not a finite number"
    );
}

#[test]
fn missing_required_column() {
    let frames = FRAMES.replace(",role,", ",kind,");
    let e = load_err(&frames);
    assert!(
        e.starts_with("SURVEY/frames.csv:1: `role`: required column is missing"),
        "{e}"
    );
}

#[test]
fn partial_pose_and_bad_role() {
    let e = load_err(&FRAMES.replace(
        "c,2,cam_m,images/c.png,query,2,0,0",
        "c,2,cam_m,images/c.png,query,2,,0",
    ));
    assert_eq!(
        e,
        "SURVEY/frames.csv:4: `odom_y`: value is missing while odom_x, odom_theta is given"
    );
    let e = load_err(&FRAMES.replace(",query,", ",target,"));
    assert_eq!(
        e,
        "SURVEY/frames.csv:4: `role`: expected `reference` or `query`, found `target`"
    );
}

#[test]
fn undecodable_image_skips_the_frame() {
    let dir = survey_dir(FRAMES);
    std::fs::write(dir.path().join("images/b.png"), b"not a png at all").expect("write");
    let s = Survey::load(dir.path()).expect("load goes on");
    assert_eq!(s.frames.len(), 3, "the frame stays listed");
    assert_eq!(s.skipped.len(), 1);
    assert_eq!(s.skipped[0].frame_id, "b");
    assert!(
        s.skipped[0].reason.contains("cannot"),
        "{}",
        s.skipped[0].reason
    );
    assert!(
        s.warnings
            .iter()
            .any(|w| w.message.contains("frame `b` skipped"))
    );
    assert_eq!(s.usable_frames(timtam_core::Role::Reference).count(), 1);
}

#[test]
fn wrong_size_and_missing_images_skip_their_frames() {
    let dir = survey_dir(FRAMES);
    write_png(&dir.path().join("images/a.png"), 9, 6);
    std::fs::remove_file(dir.path().join("images/c.png")).expect("rm");
    let s = Survey::load(dir.path()).expect("load goes on");
    let reasons: Vec<(&str, &str)> = s
        .skipped
        .iter()
        .map(|k| (k.frame_id.as_str(), k.reason.as_str()))
        .collect();
    assert_eq!(reasons.len(), 2);
    let a = reasons.iter().find(|r| r.0 == "a").expect("a skipped").1;
    assert!(a.ends_with("is 9x6, its camera is 8x6"), "{a}");
    let c = reasons.iter().find(|r| r.0 == "c").expect("c skipped").1;
    assert!(c.ends_with("does not exist"), "{c}");
    // Without the header check the same survey loads untouched.
    let s = Survey::load_with(dir.path(), ImageCheck::None).expect("loads");
    assert!(s.skipped.is_empty());
}

#[test]
fn optional_files_are_validated() {
    let dir = survey_dir(FRAMES);
    std::fs::write(
        dir.path().join("anchors.csv"),
        "frame_id,x,y,theta\nzz,1,2,\n",
    )
    .expect("write");
    let e = Survey::load(dir.path()).expect_err("fails").to_string();
    assert!(
        e.ends_with("anchors.csv:2: `frame_id`: no frame `zz` in frames.csv"),
        "{e}"
    );
    std::fs::write(
        dir.path().join("anchors.csv"),
        "frame_id,x,y,theta\na,1,2,\n",
    )
    .expect("write");
    std::fs::write(
        dir.path().join("galleries.csv"),
        "gallery,z_min,z_max,width_m\ng,0,5,0\n",
    )
    .expect("write");
    let e = Survey::load(dir.path()).expect_err("fails").to_string();
    assert!(
        e.ends_with("galleries.csv:2: `width_m`: width must be positive, found 0"),
        "{e}"
    );
    std::fs::write(
        dir.path().join("galleries.csv"),
        "gallery,z_min,z_max,width_m\ng,0,5,4\n",
    )
    .expect("write");
    std::fs::write(
        dir.path().join("access_points.csv"),
        "bssid,x,y,z,normal_x,normal_y,gallery\nAA:BB,0,0,3,0,0,g\n",
    )
    .expect("write");
    std::fs::write(
        dir.path().join("rssi.csv"),
        "time_s,bssid,rssi_dbm\n0,aa:bb,-50\n0,cc:dd,-70\n1,aa:bb,-52\n",
    )
    .expect("write");
    std::fs::write(dir.path().join("edges.csv"), "from,to\nn0,n9\n").expect("write");
    std::fs::write(
        dir.path().join("nodes.csv"),
        "node_id,x,y,z,gallery\nn0,0,0,1,g\nn1,2,0,1,g\n",
    )
    .expect("write");
    let e = Survey::load(dir.path()).expect_err("fails").to_string();
    assert!(
        e.ends_with("edges.csv:2: `to`: no node `n9` in nodes.csv"),
        "{e}"
    );
    std::fs::write(dir.path().join("edges.csv"), "from,to\nn0,n1\n").expect("write");
    let s = Survey::load(dir.path()).expect("loads");
    assert_eq!(
        s.access_points[0].bssid, "aa:bb",
        "BSSIDs are matched case-insensitively"
    );
    assert!(
        s.warnings
            .iter()
            .any(|w| w.message.contains("zero-length wall normal"))
    );
    assert_eq!(s.scans.len(), 2);
    assert_eq!(s.scans[0].readings.len(), 2);
    assert_eq!(s.all_anchors()[0].pose.theta, None);
    let graph = s.graph.as_ref().expect("graph");
    assert_eq!(graph.edges, vec![(0, 1)]);
}

#[test]
fn g2o_graph_takes_galleries_by_height() {
    let dir = survey_dir(FRAMES);
    std::fs::write(
        dir.path().join("galleries.csv"),
        "gallery,z_min,z_max,width_m\nup,0,5,4\ndown,-20,-15,4\n",
    )
    .expect("write");
    std::fs::write(
        dir.path().join("graph.g2o"),
        "VERTEX_SE3:QUAT 0 0 0 1.5 0 0 0 1\nVERTEX_SE3:QUAT 1 0 0 -18 0 0 0 1\nEDGE_SE3:QUAT 0 1 0 0 -19.5 0 0 0 1 1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1\n",
    )
    .expect("write");
    let s = Survey::load(dir.path()).expect("loads");
    let g = s.graph.as_ref().expect("graph");
    assert_eq!(g.nodes[0].gallery.as_deref(), Some("up"));
    assert_eq!(g.nodes[1].gallery.as_deref(), Some("down"));
    assert_eq!(g.edges, vec![(0, 1)]);
    std::fs::write(dir.path().join("graph.g2o"), "VERTEX_SE2 0 0 0\n").expect("write");
    let e = Survey::load(dir.path()).expect_err("fails").to_string();
    assert!(
        e.ends_with("graph.g2o:1: VERTEX_SE2 expects 3 values, found 2"),
        "{e}"
    );
}

#[test]
fn survey_round_trips_through_write() {
    let dir = survey_dir(FRAMES);
    let s = Survey::load(dir.path()).expect("loads");
    let out = tempfile::tempdir().expect("tempdir");
    s.data.write(out.path()).expect("writes");
    let mut again = Survey::load_with(out.path(), ImageCheck::None).expect("reloads");
    again.root = s.root.clone();
    assert_eq!(again.frames, s.frames);
    assert_eq!(again.manifest, s.manifest);
}

#[test]
fn images_outside_the_survey_folder_skip_their_frames_with_a_warning() {
    // An image that exists but lies outside the folder, and an absolute path.
    let outside = tempfile::tempdir().expect("tempdir");
    let png = outside.path().join("outside.png");
    write_png(&png, 8, 6);
    let dir = survey_dir(FRAMES);
    let rel = pathdiff(&png, dir.path());
    let frames = FRAMES
        .replace("images/a.png", &rel)
        .replace("images/c.png", &png.display().to_string());
    std::fs::write(dir.path().join("frames.csv"), frames).expect("write");
    for check in [ImageCheck::Headers, ImageCheck::None] {
        let s = Survey::load_with(dir.path(), check).expect("load goes on");
        let skipped: Vec<&str> = s.skipped.iter().map(|k| k.frame_id.as_str()).collect();
        assert_eq!(skipped, ["a", "c"], "{:?}", s.skipped);
        assert!(
            s.skipped[0].reason.contains("leaves its folder"),
            "{:?}",
            s.skipped
        );
        assert!(
            s.skipped[1].reason.contains("is absolute"),
            "{:?}",
            s.skipped
        );
        let w: Vec<String> = s.warnings.iter().map(|w| w.to_string()).collect();
        assert!(
            w.iter()
                .any(|w| w.contains("frames.csv:2: `image`") && w.contains("`a`")),
            "{w:?}"
        );
        assert!(
            w.iter().any(|w| w.contains("frames.csv:4: `image`")),
            "{w:?}"
        );
        // The frame inside is used.
        assert_eq!(s.usable_frames(timtam_core::Role::Reference).count(), 1);
    }
}

/// `to` as a path relative to `from` (both absolute), climbing with `..`.
fn pathdiff(to: &Path, from: &Path) -> String {
    let depth = from.components().count() - 1;
    let mut rel = "../".repeat(depth);
    rel.push_str(
        to.strip_prefix("/")
            .expect("absolute")
            .to_str()
            .expect("utf-8"),
    );
    rel
}

#[test]
fn an_anchor_into_a_header_only_frames_csv_says_frames_csv_is_empty() {
    let header = FRAMES.lines().next().expect("header").to_string() + "\n";
    let dir = survey_dir(&header);
    std::fs::write(
        dir.path().join("anchors.csv"),
        "frame_id,x,y,theta\na,0,0,0\n",
    )
    .expect("write");
    let e = Survey::load(dir.path()).expect_err("no frames").to_string();
    let e = e.replace(&dir.path().display().to_string(), "SURVEY");
    assert_eq!(
        e,
        "SURVEY/anchors.csv:2: `frame_id`: no frame `a`: frames.csv has no frames (only its header)"
    );
}

#[test]
fn a_g2o_edge_to_an_unknown_vertex_names_its_line() {
    let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 7 1 0 0 1 0 0 1 0 1\n";
    let e = timtam_core::survey::parse_g2o(Path::new("g.g2o"), text)
        .expect_err("vertex 7 is not defined")
        .to_string();
    assert_eq!(e, "g.g2o:4: the edge names vertex 7, which is not defined");
}

#[test]
fn coarse_sigmas_need_their_coarse_pose_and_all_three_columns() {
    let header = "frame_id,time_s,camera,image,role,coarse_x,coarse_y,coarse_theta,coarse_sigma_axial_m,coarse_sigma_traverse_m,coarse_sigma_theta_rad\n";
    let good = format!(
        "{header}a,0,cam_m,images/a.png,reference,,,,,,\nc,2,cam_m,images/c.png,query,2,0,0,0.5,0.2,0.05\n"
    );
    let dir = survey_dir(&good);
    let s = Survey::load(dir.path()).expect("loads");
    let sigma = s.frames[1].coarse_sigma.expect("sigmas");
    assert_eq!(
        [sigma.axial_m, sigma.traverse_m, sigma.theta_rad],
        [0.5, 0.2, 0.05]
    );
    assert_eq!(
        load_err(&good.replace("query,2,0,0,0.5", "query,,,,0.5")),
        "SURVEY/frames.csv:3: `coarse_sigma_axial_m`: a coarse sigma is given without coarse_x, coarse_y, coarse_theta"
    );
    assert_eq!(
        load_err(&good.replace("0.5,0.2,0.05", "0.5,,0.05")),
        "SURVEY/frames.csv:3: `coarse_sigma_traverse_m`: value is missing while coarse_sigma_axial_m, coarse_sigma_theta_rad is given"
    );
}
