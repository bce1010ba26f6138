//! The studio, driven headlessly through its real UI (egui_kittest, wgpu): the views
//! that matter rendered as snapshots (refreshed with `UPDATE_SNAPSHOTS=1`; the same run
//! writes the PNGs the README shows into `screenshots/`), and the main interactions
//! driven by their labels.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use egui_kittest::Harness;
use egui_kittest::kittest::{NodeT, Queryable};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use timtam_studio::studio::{Selection, Studio};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey")
}

fn screenshots() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../screenshots")
}

const WINDOW: egui::Vec2 = egui::Vec2::new(1400.0, 860.0);

fn harness(studio: Studio) -> Harness<'static, Studio> {
    Harness::builder()
        .with_size(WINDOW)
        .wgpu()
        .build_ui_state(|ui, studio: &mut Studio| studio.ui(ui), studio)
}

/// The parameters these tests build with: the defaults with the frames' registration
/// off. Registering the sample's 213 pairs is most of a build's time, and every edit
/// rebuilds; the registration is tested in `tests/register.rs`, and here by the edge
/// review's test, which keeps it. Set after `open`, before the load job reports, so
/// the first build uses them.
fn without_registration(studio: &mut Studio) {
    studio.project.editable.params.register.neighbours = 0;
    studio.reset_params_editor();
}

/// A studio on the sample survey with its own config folder, every job finished.
fn opened(dir: &Path) -> Harness<'static, Studio> {
    let mut studio = Studio::new(Some(dir.to_path_buf()));
    studio.open(&sample());
    without_registration(&mut studio);
    let mut h = harness(studio);
    settle(&mut h);
    h
}

/// Steps frames until no job runs.
fn settle(h: &mut Harness<'static, Studio>) {
    let start = Instant::now();
    loop {
        h.step();
        if !h.state().jobs.any_running() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "jobs did not finish"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the notifications' toasts fade from the pictures.
    for n in h.state_mut().notifications.iter_mut() {
        n.at -= Duration::from_secs(60);
    }
    h.run_steps(3);
}

/// The part of the window a snapshot checks.
#[derive(Clone, Copy)]
enum Region {
    /// The whole window (the layout is what is tested).
    Window,
    /// The map canvas.
    Canvas,
    /// The side panel beside the canvas.
    SidePanel,
    /// The window (egui::Window) whose id is made from this.
    Area(&'static str),
}

/// Checks `region` of the current frame against the stored snapshot
/// (`app/tests/snapshots/NAME.png`, egui_kittest's default tolerance and a handful of
/// pixels). With `UPDATE_SNAPSHOTS=1` the snapshot is rewritten, and so is the
/// whole-window picture the README shows (`screenshots/NAME.png`); otherwise nothing
/// tracked is written.
fn picture(h: &mut Harness<'static, Studio>, name: &str, region: Region) {
    picture_within(h, name, region, 8);
}

/// [`picture`] with up to `max_failed_pixels` differing: for plots of results that
/// the AVX2 and the scalar code give a fraction of a micrometre apart (the warp's fused
/// multiply-add rounds a sample 1/256 of a grey level differently), which moves a
/// plotted point, or an axis fitted to the points, by a pixel.
fn picture_within(
    h: &mut Harness<'static, Studio>,
    name: &str,
    region: Region,
    max_failed_pixels: usize,
) {
    let image = h.render().expect("renders");
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        image
            .save(screenshots().join(format!("{name}.png")))
            .expect("writes the screenshot");
    }
    let canvas = h.get_by_label("Map canvas").rect();
    let rect = match region {
        Region::Window => egui::Rect::from_min_size(egui::Pos2::ZERO, WINDOW),
        Region::Canvas => canvas,
        Region::SidePanel => egui::Rect::from_min_max(
            egui::pos2(canvas.max.x, canvas.min.y),
            egui::pos2(WINDOW.x, canvas.max.y),
        ),
        Region::Area(id) => h
            .ctx
            .memory(|m| m.area_rect(egui::Id::unique(id)))
            .expect("the window is open"),
    };
    let ppp = h.ctx.pixels_per_point();
    let (x0, y0) = (
        (rect.min.x * ppp).max(0.0) as u32,
        (rect.min.y * ppp).max(0.0) as u32,
    );
    let (x1, y1) = (
        ((rect.max.x * ppp) as u32).min(image.width()),
        ((rect.max.y * ppp) as u32).min(image.height()),
    );
    assert!(
        x1 > x0 + 50 && y1 > y0 + 50,
        "{name}: region {rect:?} is too small"
    );
    let crop = image::imageops::crop_imm(&image, x0, y0, x1 - x0, y1 - y0).to_image();
    egui_kittest::image_snapshot_options(
        &crop,
        name,
        &egui_kittest::SnapshotOptions::new().max_failed_pixels(max_failed_pixels),
    );
}

#[test]
fn the_sample_survey_opens_with_its_mosaic() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let s = h.state();
    assert!(s.survey.is_some());
    assert_eq!(s.map.levels.len(), 2);
    assert!(s.map.frames_done > 100);
    assert!(s.refine_map.is_some());
    picture(&mut h, "studio-sample", Region::Window);
}

#[test]
fn each_layer_renders_with_its_legend() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    h.get_by_label("Mosaic").click();
    h.get_by_label("Validity").click();
    h.run_steps(4);
    assert!(!h.state().layers.styles[0].visible && h.state().layers.styles[1].visible);
    picture(&mut h, "studio-validity", Region::Canvas);
    h.get_by_label("Validity").click();
    h.get_by_label("Weight").click();
    h.run_steps(4);
    assert!(h.state().layers.styles[2].visible);
    picture(&mut h, "studio-weight", Region::Canvas);
    // Blend: the mosaic under a half-transparent weight layer.
    h.get_by_label("Mosaic").click();
    h.run_steps(4);
    assert!(h.state().layers.styles[0].visible && h.state().layers.styles[2].visible);
}

#[test]
fn the_relief_layer_shows_the_back_in_millimetres_with_its_legend() {
    let dir = tempfile::tempdir().unwrap();
    let mut studio = Studio::new(Some(dir.path().to_path_buf()));
    studio.open(&sample());
    // The relief needs the registrations it is estimated with.
    studio.project.editable.params.relief.estimate = true;
    studio.reset_params_editor();
    let mut h = harness(studio);
    settle(&mut h);
    let level = h.state().level;
    assert!(
        h.state().map.levels[level].relief.is_some(),
        "the shown level has its relief"
    );
    h.get_by_label("Relief of the back").click();
    h.run_steps(4);
    assert!(h.state().layers.relief.visible);
    picture(&mut h, "studio-relief", Region::Canvas);
}

#[test]
fn the_rssi_overlay_colours_nodes_by_probability() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    h.get_by_label("Pose graph (RSSI probability)").click();
    h.get_by_label("Wi-Fi").click();
    h.run_steps(4);
    let scans = h
        .state()
        .rssi
        .as_ref()
        .expect("likelihoods computed")
        .scans
        .len();
    assert!(scans > 50);
    // A scan in the upper drift, where several known APs are heard.
    h.state_mut().scan = 40;
    h.run_steps(4);
    h.get_by_label_contains("candidates of");
    picture(&mut h, "studio-rssi", Region::Canvas);
}

fn canvas_centre(h: &Harness<'static, Studio>) -> egui::Pos2 {
    h.get_by_label("Map canvas").rect().center()
}

fn drag(h: &mut Harness<'static, Studio>, from: egui::Pos2, to: egui::Pos2) {
    h.event(egui::Event::PointerMoved(from));
    h.step();
    h.event(egui::Event::PointerButton {
        pos: from,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: egui::Modifiers::NONE,
    });
    h.step();
    for k in 1..=8 {
        let p = from + (to - from) * (k as f32 / 8.0);
        h.event(egui::Event::PointerMoved(p));
        h.step();
    }
    h.event(egui::Event::PointerButton {
        pos: to,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: egui::Modifiers::NONE,
    });
    h.step();
}

#[test]
fn a_click_in_anchor_mode_adds_an_anchor_and_undo_removes_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let before = h.state().project.editable.anchors.len();
    h.get_by_label("Anchor").click();
    h.run_steps(4);
    let centre = canvas_centre(&h);
    // Where the click lands on the map, read before the rebuild it starts can move the
    // view.
    let at = h
        .state()
        .view
        .world_from_screen(h.get_by_label("Map canvas").rect(), centre);
    h.get_by_label("Map canvas").click();
    h.run_steps(4);
    let s = h.state();
    assert_eq!(
        s.project.editable.anchors.len(),
        before + 1,
        "one anchor added"
    );
    let added = s.project.editable.anchors.last().unwrap();
    assert_eq!(added.pose.theta, None, "a click leaves the heading free");
    assert!((added.pose.x - at[0]).abs() < 0.05 && (added.pose.y - at[1]).abs() < 0.05);
    // The reference poses are solved again and the mosaic follows.
    settle(&mut h);
    assert!(h.state().refine_map.is_some());
    picture(&mut h, "studio-anchor", Region::Canvas);
    // Undo (Ctrl+Z) removes it; redo (Ctrl+Shift+Z) brings it back.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert_eq!(h.state().project.editable.anchors.len(), before);
    h.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::Z,
    );
    h.run_steps(4);
    assert_eq!(h.state().project.editable.anchors.len(), before + 1);
    // The edit was autosaved: a crash loses nothing.
    // (to the survey's own autosave file, in the studio's folder).
    let autosave = h.state().autosave_path.clone().expect("an autosave file");
    assert!(autosave.starts_with(dir.path()), "{}", autosave.display());
    let saved = timtam_studio::studio::project::Project::load(&autosave).expect("autosaved");
    assert_eq!(saved.editable.anchors.len(), before + 1);
    settle(&mut h);
}

#[test]
fn an_initial_pose_is_set_by_click_and_drag() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    h.get_by_label("Initial pose").click();
    h.run_steps(4);
    let c = canvas_centre(&h);
    drag(&mut h, c, c + egui::vec2(80.0, -40.0));
    h.run_steps(4);
    let s = h.state();
    let pose = s
        .project
        .editable
        .initial_poses
        .get("q00010")
        .expect("the first query frame on the shown level got an initial pose");
    let start = s
        .view
        .world_from_screen(h.get_by_label("Map canvas").rect(), c);
    assert!((pose[0] - start[0]).abs() < 0.05 && (pose[1] - start[1]).abs() < 0.05);
    // Dragged right and up the screen: north up, so heading atan2(40, 80).
    assert!(
        (pose[2] - (40f64).atan2(80.0)).abs() < 0.02,
        "heading {}",
        pose[2]
    );
    picture(&mut h, "studio-initial-pose", Region::Canvas);
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert!(h.state().project.editable.initial_poses.is_empty());
}

#[test]
fn a_refinement_run_opens_the_inspector_on_a_failed_query() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    // An operator's initial pose 3 m off: this query cannot be refined.
    let gt = {
        let s = h.state();
        let f = s
            .survey
            .as_ref()
            .unwrap()
            .frames
            .iter()
            .find(|f| f.frame_id == "q00005")
            .unwrap();
        f.gt.unwrap()
    };
    h.state_mut().edit(
        timtam_studio::studio::project::EditKind::InitialPoses,
        "Initial pose",
        |e| {
            e.initial_poses
                .insert("q00005".into(), [gt.x + 3.0, gt.y, gt.theta]);
        },
    );
    h.get_by_label("Runs").click();
    h.run_steps(4);
    h.get_by_label_contains("(not calibrated on this map)");
    // The map calibrates its gate on its own held-out frames; its refinements use it.
    h.get_by_label("Calibrate gate").click();
    settle(&mut h);
    let gate = h
        .state()
        .project
        .gate
        .clone()
        .expect("the gate is calibrated");
    assert!(
        gate.pseudo_queries >= 40,
        "{} pseudo-queries",
        gate.pseudo_queries
    );
    assert_eq!(
        h.state().refine_map.as_ref().and_then(|m| m.gate.clone()),
        Some(gate.clone()),
        "the map's refinements use its gate"
    );
    h.get_by_label_contains(&format!(
        "Gate: calibrated ≥ 0.90, {}",
        match gate.source {
            timtam_core::gate::GateSource::Fitted => "the map's own model",
            timtam_core::gate::GateSource::Shipped => "the shipped model, checked on this map",
        }
    ))
    .click();
    h.run_steps(4);
    h.get_by_label_contains(&gate.summary()[0]);
    h.get_by_label("Refine queries").click();
    settle(&mut h);
    let run = h.state().project.runs.last().expect("a run").clone();
    let queries = h
        .state()
        .survey
        .as_ref()
        .unwrap()
        .usable_frames(timtam_core::Role::Query)
        .count();
    assert!(queries > 10);
    assert_eq!(run.results.len(), queries);
    let failed = run.results.iter().find(|r| r.frame_id == "q00005").unwrap();
    assert!(!failed.applied, "3 m off is outside the window");
    assert!(run.results.iter().filter(|r| r.applied).count() >= 19);
    // The Runs tab shows the run against ground truth, as `timtam eval` reports it.
    let summary = timtam_core::pipeline::evaluate_results(&run.results);
    h.get_by_label_contains(&format!(
        "Against ground truth ({} queries): {}",
        summary.queries,
        summary.describe()
    ));
    // Filter to the queries not applied and open the failed one.
    h.get_by_label("not applied").click();
    h.run_steps(4);
    h.get_by_label("q00005").click();
    settle(&mut h);
    assert!(
        h.state()
            .inspection
            .as_ref()
            .is_some_and(|i| i.frame_id == "q00005")
    );
    h.get_by_label_contains("not applied:");
    h.get_by_label_contains("score surface");
    // A reviewer's verdict is saved in the project.
    h.get_by_label("Needs re-survey").click();
    h.run_steps(4);
    let v = h.state().project.editable.verdicts[&0]["q00005"].clone();
    assert_eq!(
        v.kind,
        timtam_studio::studio::project::VerdictKind::NeedsResurvey
    );
    picture(&mut h, "studio-inspector", Region::Area("inspector"));
    // The run's table (filtered) and plots, with their axes' units and tick labels.
    picture_within(&mut h, "studio-runs", Region::SidePanel, 400);
    // The note is typed into a draft and becomes one undoable edit when the field
    // loses focus; undo brings back the note before it, redo the new one.
    let note = h.get_by_label("Note");
    note.focus();
    note.set_text_value_accesskit("fall of ground since the survey");
    h.run_steps(2);
    let note_of = |h: &Harness<'static, Studio>| {
        h.state().project.editable.verdicts[&0]["q00005"]
            .note
            .clone()
    };
    assert_eq!(note_of(&h), "", "nothing is recorded while typing");
    h.key_press(egui::Key::Escape);
    h.run_steps(4);
    assert_eq!(note_of(&h), "fall of ground since the survey");
    assert_eq!(h.state().history.can_undo(), Some("Note on q00005"));
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert_eq!(note_of(&h), "");
    assert_eq!(
        h.state().project.editable.verdicts[&0]["q00005"].kind,
        timtam_studio::studio::project::VerdictKind::NeedsResurvey,
        "undoing the note keeps the verdict"
    );
    h.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::Z,
    );
    h.run_steps(4);
    assert_eq!(note_of(&h), "fall of ground since the survey");
    let path = dir.path().join("review.timtam.json");
    h.state_mut().save_project(Some(path.clone()));
    let saved = timtam_studio::studio::project::Project::load(&path).unwrap();
    assert_eq!(saved.runs[0].verdicts["q00005"].kind, v.kind);
    assert_eq!(
        saved.runs[0].verdicts["q00005"].note,
        "fall of ground since the survey"
    );
    // A query the track placed (no odometry, its coarse pose missed) says where its
    // search started.
    assert!(
        h.query_by_label_contains("placed queries beside it")
            .is_none()
    );
    let tracked = timtam_core::geometry::Pose2::new(gt.x + 0.1, gt.y, gt.theta);
    if let Some(r) = h
        .state_mut()
        .project
        .runs
        .last_mut()
        .and_then(|run| run.results.iter_mut().find(|r| r.frame_id == "q00005"))
    {
        r.tracked = Some(tracked);
    }
    h.run_steps(4);
    h.get_by_label_contains("where the placed queries beside it in time put it");
    h.get_by_label("tracked");
}

#[test]
fn the_parameters_panel_names_every_field_in_error_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    h.get_by_label("Parameters").click();
    h.run_steps(4);
    let field = h.get_by_label("mosaic.l_patch");
    field.focus();
    field.set_text_value_accesskit("20");
    h.run_steps(4);
    let field = h.get_by_label("refine.threshold");
    field.focus();
    field.set_text_value_accesskit("abc");
    h.run_steps(4);
    // Both wrong fields at once, each named.
    let errors = h.state().params_editor.errors.clone();
    assert_eq!(errors.len(), 2, "{errors:?}");
    let keys: Vec<&str> = errors.iter().map(|e| e.key.as_str()).collect();
    assert!(keys.contains(&"mosaic.l_patch") && keys.contains(&"refine.threshold"));
    let l_patch = errors.iter().find(|e| e.key == "mosaic.l_patch").unwrap();
    assert!(l_patch.message.contains("odd"), "{errors:?}");
    h.get_by_label_contains("must be odd");
    h.get_by_label_contains("`refine.threshold`:");
    // A named value is a choice, not free text.
    h.get_by_label("refine.score").click();
    h.run_steps(3);
    h.get_by_label("zncc");
    h.key_press(egui::Key::Escape);
    h.run_steps(3);
    // Apply does nothing while the fields are invalid.
    h.get_by_label("Apply").click();
    h.run_steps(4);
    assert_eq!(h.state().project.editable.params.mosaic.l_patch, 21);
    picture(&mut h, "studio-params-error", Region::SidePanel);
    let field = h.get_by_label("mosaic.l_patch");
    field.set_text_value_accesskit("19");
    h.run_steps(4);
    let field = h.get_by_label("refine.threshold");
    field.set_text_value_accesskit("0.95");
    h.run_steps(4);
    assert!(h.state().params_editor.errors.is_empty());
    h.get_by_label("Apply").click();
    h.run_steps(4);
    assert_eq!(h.state().project.editable.params.mosaic.l_patch, 19);
    assert_eq!(h.state().project.editable.params.refine.threshold, 0.95);
    settle(&mut h);
}

#[test]
fn the_timeline_shows_the_mosaic_after_frame_n() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let full: usize = h.state().map.levels.iter().map(|l| l.tiles.len()).sum();
    let solved = h.state().poses.clone().unwrap();
    h.state_mut().start_build(Some(30));
    settle(&mut h);
    let s = h.state();
    assert_eq!(s.map.frames_done, 30);
    // Nothing the poses depend on changed: the timeline reuses them, not registering
    // every pair again.
    assert!(std::sync::Arc::ptr_eq(&solved, s.poses.as_ref().unwrap()));
    let partial: usize = s.map.levels.iter().map(|l| l.tiles.len()).sum();
    assert!(partial < full, "{partial} of {full} tiles after 30 frames");
    assert!(
        s.refine_map.is_some(),
        "the finished mosaic stays the refinement's"
    );
    picture(&mut h, "studio-timeline", Region::Window);
}

#[test]
fn the_ui_never_waits_for_a_running_build() {
    let dir = tempfile::tempdir().unwrap();
    let mut studio = Studio::new(Some(dir.path().to_path_buf()));
    // 25 ms a frame: the sample's 111 frames take about 3 s.
    studio.jobs.build_throttle = Duration::from_millis(25);
    studio.open(&sample());
    without_registration(&mut studio);
    let mut h = harness(studio);
    let start = Instant::now();
    let mut frames_while_building = 0;
    let mut slowest = Duration::ZERO;
    let mut seen_progress = Vec::new();
    while h.state().jobs.any_running() {
        let t = Instant::now();
        h.step();
        slowest = slowest.max(t.elapsed());
        if h.state()
            .jobs
            .is_running(timtam_studio::studio::jobs::JobKind::Build)
        {
            frames_while_building += 1;
            if let Some(b) = &h.state().building {
                seen_progress.push(b.frames_done);
            }
        }
        std::thread::sleep(Duration::from_millis(15));
        assert!(start.elapsed() < Duration::from_secs(60));
    }
    let build_time = start.elapsed();
    seen_progress.dedup();
    println!(
        "{frames_while_building} frames painted during a {build_time:?} build, slowest {slowest:?}, {} distinct progress states",
        seen_progress.len()
    );
    assert!(build_time > Duration::from_secs(2));
    assert!(frames_while_building > 20, "frames kept coming");
    assert!(
        seen_progress.len() > 5,
        "the mosaic grew on screen: {seen_progress:?}"
    );
    // A frame that waited on the job would take as long as the build.
    assert!(slowest < build_time / 4, "a frame blocked for {slowest:?}");
}

#[test]
fn g2o_imports_onto_the_map_and_geojson_exports() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let public = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/intel_excerpt.g2o");
    h.state_mut().open(&public);
    h.run_steps(4);
    let (_, graph) = h.state().imported_graph.as_ref().expect("imported");
    assert_eq!((graph.nodes.len(), graph.edges.len()), (9, 8));
    h.get_by_label("Imported g2o graph");
    let out = dir.path().join("geojson");
    h.state_mut().export_geojson(&out);
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("anchors.geojson")).unwrap())
            .unwrap();
    assert!(doc["crs"].is_object());
    assert!(out.join("edges.geojson").exists());
    h.state_mut().export_g2o(dir.path());
    assert!(dir.path().join("trajectory.g2o").exists());
    // The same files as `timtam export-g2o` writes, the vertex ids included.
    assert!(dir.path().join("trajectory_vertices.csv").exists());
}

/// The sample with a wheel that slips once: every odometry pose from `r00020` on is
/// 0.8 m short, so the odometry edge into it disagrees with the registrations.
fn slipping_sample(dir: &Path) -> PathBuf {
    let survey = dir.join("slipping");
    std::fs::create_dir_all(survey.join("images")).unwrap();
    for entry in std::fs::read_dir(sample()).unwrap().flatten() {
        if entry.path().is_file() {
            std::fs::copy(entry.path(), survey.join(entry.file_name())).unwrap();
        }
    }
    for entry in std::fs::read_dir(sample().join("images"))
        .unwrap()
        .flatten()
    {
        std::fs::copy(entry.path(), survey.join("images").join(entry.file_name())).unwrap();
    }
    let text = std::fs::read_to_string(survey.join("frames.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header: Vec<String> = lines[0].split(',').map(String::from).collect();
    let col = header.iter().position(|c| c == "odom_x").unwrap();
    for line in lines.iter_mut().skip(1) {
        let mut cells: Vec<String> = line.split(',').map(String::from).collect();
        let id: u32 = cells[0][1..].parse().unwrap();
        if cells[0].starts_with('r') && id >= 20 {
            let x: f64 = cells[col].parse().unwrap();
            cells[col] = format!("{}", x - 0.8);
            *line = cells.join(",");
        }
    }
    std::fs::write(survey.join("frames.csv"), lines.join("\n") + "\n").unwrap();
    survey
}

#[test]
fn a_disagreeing_edge_is_drawn_listed_rejected_and_the_rejection_undone() {
    let dir = tempfile::tempdir().unwrap();
    let survey = slipping_sample(dir.path());
    let mut studio = Studio::new(Some(dir.path().join("config")));
    studio.open(&survey);
    let mut h = harness(studio);
    settle(&mut h);
    // The edge into the slip disagrees, and the Layers tab lists it.
    let disagreeing: Vec<String> = h
        .state()
        .poses
        .as_ref()
        .unwrap()
        .edges
        .iter()
        .filter(|e| e.disagrees())
        .map(|e| format!("{} {} - {}", e.kind.name(), e.from, e.to))
        .collect();
    assert!(
        disagreeing.iter().any(|e| e.contains("r00019 - r00020")),
        "{disagreeing:?}"
    );
    h.get_by_label_contains("disagree with the rest");
    h.get_by_label("Registration edges (by residual)").click();
    h.run_steps(4);
    assert!(h.state().overlays.edges);
    h.get_by_label_contains("odometry r00019 - r00020").click();
    h.run_steps(4);
    picture(&mut h, "studio-edges", Region::Canvas);
    let first_poses = h.state().poses.as_ref().unwrap().world_from_vehicle.clone();
    let pairs = h
        .state()
        .poses
        .as_ref()
        .unwrap()
        .registration
        .as_ref()
        .unwrap()
        .pairs;
    // Reject it: the poses re-solve without it and the list says so. The images, the
    // seeds and the parameters are unchanged, so every registration is the last
    // build's.
    h.get_by_label("Reject").click();
    h.run_steps(4);
    assert_eq!(h.state().project.editable.edge_reviews.len(), 1);
    settle(&mut h);
    assert_eq!(h.state().jobs.registrations_remembered(), pairs);
    let rejected = slip_edge(&h);
    assert_eq!(
        rejected.review,
        Some(timtam_core::anchors::EdgeReview::Rejected)
    );
    assert_eq!(rejected.weight, 0.0);
    h.get_by_label("rejected");
    // Undo brings the edge back to the solver's judgement.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert!(h.state().project.editable.edge_reviews.is_empty());
    settle(&mut h);
    let back = slip_edge(&h);
    assert!(back.review.is_none() && back.disagrees(), "{back:?}");
    // With the remembered registrations, the same poses as the first solve, bit for bit.
    assert_eq!(h.state().jobs.registrations_remembered(), 2 * pairs);
    assert_eq!(
        h.state().poses.as_ref().unwrap().world_from_vehicle,
        first_poses
    );
    // An anchor added: every guessed pose moves, but the registrations' seeds are
    // odometry's, so the re-solve registers nothing again.
    let anchors = h.state().project.editable.anchors.len();
    h.get_by_label("Anchor").click();
    h.run_steps(4);
    h.get_by_label("Map canvas").click();
    h.run_steps(4);
    assert_eq!(h.state().project.editable.anchors.len(), anchors + 1);
    settle(&mut h);
    assert_ne!(
        h.state().poses.as_ref().unwrap().world_from_vehicle,
        first_poses
    );
    assert_eq!(h.state().jobs.registrations_remembered(), 3 * pairs);
}

/// The odometry edge into the slip of [`slipping_sample`], as last solved.
fn slip_edge(h: &Harness<'static, Studio>) -> timtam_core::anchors::EdgeResidual {
    h.state()
        .poses
        .as_ref()
        .unwrap()
        .edges
        .iter()
        .find(|e| e.from == "r00019" && e.to == "r00020")
        .cloned()
        .unwrap()
}

/// A file dropped on the window, as the windowing integration hands it over.
#[derive(Debug)]
struct Dropped(PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &Path {
        &self.0
    }
    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

#[test]
fn a_ros2_bag_dropped_on_the_window_imports_through_its_dialog_and_opens() {
    // A fixed folder, so that the paths the dialog shows are the same in every run.
    let root = std::env::temp_dir().join("timtam-studio-bag");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let bag = root.join("drive.mcap");
    let sample_survey = timtam_core::Survey::load(&sample()).unwrap();
    timtam_core::bag::fixture::write_mcap(&sample_survey, timtam_core::Role::Reference, &bag)
        .unwrap();
    let references = sample_survey
        .frames
        .iter()
        .filter(|f| f.role == timtam_core::Role::Reference)
        .count();
    let config = tempfile::tempdir().unwrap();
    let mut h = harness(Studio::new(Some(config.path().to_path_buf())));
    h.input_mut()
        .dropped_files
        .push(std::sync::Arc::new(Dropped(bag.clone())));
    settle(&mut h);
    {
        let dialog = h.state().import_bag.as_ref().expect("the dialog is open");
        let o = &dialog.options;
        assert_eq!(o.image_topic.as_deref(), Some("/camera/image/compressed"));
        assert_eq!(o.camera_info_topic.as_deref(), Some("/camera/camera_info"));
        assert_eq!(o.odom_topic.as_deref(), Some("/odom"));
        assert_eq!(o.gt_topic.as_deref(), Some("/ground_truth"));
        assert_eq!(dialog.out, root.join("drive-survey").display().to_string());
        assert!(dialog.not_ready().is_none());
    }
    h.get_by_label("Import").click();
    settle(&mut h);
    let survey = h
        .state()
        .survey
        .clone()
        .expect("the imported survey opened");
    assert_eq!(survey.frames.len(), references);
    assert_eq!(survey.root, root.join("drive-survey"));
    let report = h
        .state()
        .import_bag
        .as_ref()
        .unwrap()
        .report
        .clone()
        .unwrap();
    assert_eq!(report.frames, references);
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert!(
        !h.state().map.levels.is_empty(),
        "the mosaic of the imported survey"
    );
    // The time it took varies from run to run; the picture shows the rest.
    h.state_mut()
        .import_bag
        .as_mut()
        .unwrap()
        .report
        .as_mut()
        .unwrap()
        .seconds = 0.1;
    h.run_steps(2);
    picture(&mut h, "studio-import-bag", Region::Area("import_bag"));
}

fn click_at(h: &mut Harness<'static, Studio>, at: egui::Pos2) {
    h.event(egui::Event::PointerMoved(at));
    h.step();
    for pressed in [true, false] {
        h.event(egui::Event::PointerButton {
            pos: at,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: egui::Modifiers::NONE,
        });
        h.step();
    }
    h.run_steps(2);
}

/// Whether the finished map's validity is set at a world point of the shown level.
fn valid_at(h: &Harness<'static, Studio>, p: [f64; 2]) -> bool {
    let s = h.state();
    let map = s.refine_map.as_ref().expect("a finished map");
    let level = map.level(&s.level_name()).expect("the shown level");
    let r = map.resolution_m;
    let (c, q) = (
        (p[0] / r).floor() as i64 - level.c0,
        (-p[1] / r).floor() as i64 - level.q0,
    );
    let (w, h2) = (level.layers.width as i64, level.layers.height as i64);
    c >= 0 && q >= 0 && c < w && q < h2 && level.layers.v[(q * w + c) as usize] != 0
}

#[test]
fn a_mask_is_drawn_edited_and_undone_and_a_frame_excluded_each_in_the_rebuilt_map() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let rect = h.get_by_label("Map canvas").rect();
    // Around a reference frame in the middle of the shown level.
    let placed = h.state().placed_frames();
    let (frame, pose) = placed[placed.len() / 2];
    let centre_world = [pose.x, pose.y];
    let centre = h.state().view.screen_from_world(rect, centre_world);
    assert!(valid_at(&h, centre_world), "mapped before the mask");
    h.get_by_label("Mask").click();
    h.run_steps(2);
    let corners = [
        centre + egui::vec2(-70.0, -45.0),
        centre + egui::vec2(70.0, -45.0),
        centre + egui::vec2(70.0, 45.0),
        centre + egui::vec2(-70.0, 45.0),
    ];
    for p in corners {
        click_at(&mut h, p);
    }
    assert_eq!(h.state().drawing.len(), 4);
    click_at(&mut h, corners[0]);
    let masks = h.state().project.editable.masks.clone().unwrap();
    assert_eq!(masks.len(), 1);
    assert_eq!(masks[0].kind, timtam_core::survey::MaskKind::NoMap);
    assert_eq!(masks[0].level, h.state().level_name());
    assert_eq!(masks[0].rings[0].len(), 5, "closed");
    settle(&mut h);
    assert!(
        !valid_at(&h, centre_world),
        "the rebuilt map has no validity inside the mask"
    );
    h.get_by_label("Delete mask 1");
    picture(&mut h, "studio-mask", Region::Canvas);

    // Drag a corner 40 points to the right: one edit, snapped to the pixel grid.
    let before = h.state().project.editable.masks.clone().unwrap()[0].rings[0].clone();
    // Where the corner is now (the side panel may have changed the canvas).
    let rect = h.get_by_label("Map canvas").rect();
    let corner = h.state().view.screen_from_world(rect, before[1]);
    drag(&mut h, corner, corner + egui::vec2(40.0, 0.0));
    let moved = h.state().project.editable.masks.clone().unwrap()[0].rings[0].clone();
    let mpp = h.state().view.metres_per_point;
    assert!(
        (moved[1][0] - before[1][0] - 40.0 * mpp).abs() < 0.02,
        "{moved:?} {before:?}"
    );
    assert_eq!(moved[0], before[0]);
    let r = 0.01;
    assert!(
        ((moved[1][0] / r).round() * r - moved[1][0]).abs() < 1e-9,
        "snapped"
    );
    settle(&mut h);
    // Undo puts the corner back, redo moves it again.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(3);
    assert_eq!(
        h.state().project.editable.masks.clone().unwrap()[0].rings[0],
        before
    );
    h.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::Z,
    );
    h.run_steps(3);
    assert_eq!(
        h.state().project.editable.masks.clone().unwrap()[0].rings[0],
        moved
    );
    settle(&mut h);

    // Drag the whole mask 30 points down: every corner moves by the same whole pixels.
    let rect = h.get_by_label("Map canvas").rect();
    let inside = h.state().view.screen_from_world(rect, centre_world);
    let before = h.state().project.editable.masks.clone().unwrap()[0].rings[0].clone();
    drag(&mut h, inside, inside + egui::vec2(0.0, 30.0));
    let shifted = h.state().project.editable.masks.clone().unwrap()[0].rings[0].clone();
    let dy = shifted[0][1] - before[0][1];
    assert!((dy + 30.0 * mpp).abs() < 0.02, "{dy}");
    for (a, b) in shifted.iter().zip(&before) {
        assert!(
            (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1] - dy).abs() < 1e-9,
            "{a:?} {b:?}"
        );
    }
    settle(&mut h);

    // Exclude the frame: it leaves the poses and the map; undo brings it back.
    let frames_before = h.state().map.frames_total;
    h.get_by_label("Select").click();
    h.state_mut().selection = Some(Selection::Frame(frame));
    h.run_steps(2);
    h.get_by_label("Exclude from the map").scroll_to_me();
    h.run_steps(3);
    h.get_by_label("Exclude from the map").click();
    h.run_steps(2);
    settle(&mut h);
    let s = h.state();
    assert_eq!(s.exclusions().len(), 1);
    assert!(s.poses.as_ref().unwrap().world_from_vehicle[frame].is_none());
    assert_eq!(s.map.frames_total, frames_before - 1);
    let frame_id = s.survey.as_ref().unwrap().frames[frame].frame_id.clone();
    h.get_by_label(&format!("Bring back {frame_id}"));
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    settle(&mut h);
    assert!(h.state().exclusions().is_empty());
    assert_eq!(h.state().map.frames_total, frames_before);
    // Written to the survey on request: a copy, so the sample stays as it is.
    let copy = dir.path().join("survey");
    copy_dir(&sample(), &copy);
    let mut h2 = opened_at(dir.path(), &copy);
    h2.state_mut().project.editable.masks = h.state().project.editable.masks.clone();
    h2.run_steps(2);
    h2.get_by_label("Write to the survey").scroll_to_me();
    h2.run_steps(3);
    h2.get_by_label("Write to the survey").click();
    h2.run_steps(2);
    let reread = timtam_core::Survey::load(&copy).unwrap();
    let edited = h.state().project.editable.masks.clone().unwrap();
    assert_eq!(reread.masks.len(), edited.len());
    for (a, b) in reread.masks[0].rings[0].iter().zip(&edited[0].rings[0]) {
        assert!(
            (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9,
            "{a:?} {b:?}"
        );
    }
    assert_eq!(reread.masks[0].kind, edited[0].kind);
    settle(&mut h2);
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

fn opened_at(config: &Path, survey: &Path) -> Harness<'static, Studio> {
    let mut studio = Studio::new(Some(config.join("other")));
    studio.open(survey);
    without_registration(&mut studio);
    let mut h = harness(studio);
    settle(&mut h);
    h
}

#[test]
fn survey_marks_are_drawn_listed_rejected_and_the_rejection_undone() {
    // A fixed folder: the snapshot shows no temporary path.
    let survey = Path::new("/tmp/timtam-studio-marks");
    let _ = std::fs::remove_dir_all(survey);
    let config = timtam_core::simulate::SimConfig {
        seed: 3,
        length_m: 20.0,
        marker_spacing_m: Some(4.0),
        anchors: false,
        ..Default::default()
    };
    timtam_core::simulate::simulate(&config, survey).expect("simulates");
    let dir = tempfile::tempdir().unwrap();
    let mut studio = Studio::new(Some(dir.path().join("config")));
    studio.open(survey);
    without_registration(&mut studio);
    let mut h = harness(studio);
    settle(&mut h);
    let first = {
        let markers = h.state().poses.as_ref().unwrap().markers.clone().unwrap();
        assert!(
            markers
                .markers
                .iter()
                .all(|m| m.status == timtam_core::markers::MarkerStatus::Used),
            "{:?}",
            markers.markers
        );
        markers.markers[0].clone()
    };
    h.get_by_label_contains("anchors from");
    // Picking a marker in the list selects it and centres the map on it.
    let name = format!("{} ({})", first.marker_id, first.level.clone().unwrap());
    h.get_by_label(&name).scroll_to_me();
    h.run_steps(2);
    h.get_by_label(&name).click();
    h.run_steps(4);
    assert_eq!(
        h.state().selection,
        Some(Selection::Marker(first.marker_id))
    );
    h.get_by_label_contains("seen by");
    h.state_mut().view.metres_per_point = 0.004;
    h.run_steps(4);
    picture(&mut h, "studio-marks", Region::Canvas);
    // Reject it: the poses re-solve without it.
    h.get_all_by_label("Reject").next().unwrap().click();
    h.run_steps(4);
    assert!(
        h.state()
            .project
            .editable
            .rejected_markers
            .contains(&first.marker_id)
    );
    settle(&mut h);
    let status = |h: &Harness<'static, Studio>| {
        h.state()
            .poses
            .as_ref()
            .unwrap()
            .markers
            .as_ref()
            .unwrap()
            .markers
            .iter()
            .find(|m| m.marker_id == first.marker_id)
            .unwrap()
            .status
            .clone()
    };
    assert_eq!(status(&h), timtam_core::markers::MarkerStatus::Rejected);
    h.get_by_label_contains("rejected,");
    // Undo brings it back.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert!(h.state().project.editable.rejected_markers.is_empty());
    settle(&mut h);
    assert_eq!(status(&h), timtam_core::markers::MarkerStatus::Used);
}

#[test]
fn other_levels_items_are_greyed_or_hidden() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    // Every gallery the sample's frames drove has its level.
    let levels = h.state().gallery_levels.clone();
    let on = |level: &str| {
        levels
            .values()
            .filter(|l| l.as_deref() == Some(level))
            .count()
    };
    assert!(on("L1") > 0 && on("L2") > 0, "{levels:?}");
    let l2 = h
        .state()
        .map
        .levels
        .iter()
        .position(|l| l.name() == "L2")
        .expect("an L2 level");
    let survey = h.state().survey.clone().unwrap();
    let graph = survey.graph.as_ref().unwrap();
    // Centre on where the two levels' galleries meet in plan: the ramp's nodes.
    let ramp: Vec<[f64; 3]> = graph
        .nodes
        .iter()
        .filter(|n| levels.get(n.gallery.as_deref().unwrap_or("")) == Some(&None))
        .map(|n| n.position)
        .collect();
    assert!(
        !ramp.is_empty(),
        "the ramp joins the levels and belongs to neither"
    );
    let mid = ramp[ramp.len() / 2];
    {
        let s = h.state_mut();
        s.level = l2;
        s.overlays.graph = true;
        s.view.centre_in_world = [mid[0], mid[1]];
        s.view.metres_per_point = 0.08;
    }
    h.run_steps(4);
    picture(&mut h, "studio-other-levels", Region::Canvas);
    // Hidden instead of greyed.
    let toggle = "Other levels' items greyed (off: hidden)";
    h.get_by_label(toggle).scroll_to_me();
    h.run_steps(2);
    h.get_by_label(toggle).click();
    h.run_steps(4);
    assert!(!h.state().overlays.other_levels_greyed);
    picture(&mut h, "studio-other-levels-hidden", Region::Canvas);
}

/// The index of level `name` in the shown map.
fn level_index(h: &Harness<'static, Studio>, name: &str) -> usize {
    h.state()
        .map
        .levels
        .iter()
        .position(|l| l.name() == name)
        .unwrap_or_else(|| panic!("a level {name}"))
}

#[test]
fn selecting_another_levels_item_shows_its_level_and_tools_refuse_to_cross_levels() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let (l1, l2) = (level_index(&h, "L1"), level_index(&h, "L2"));
    assert_eq!(h.state().level, l1, "the map opens on L1");
    // The anchor list: r00069 is anchored on L2.
    let (at, anchor) = {
        let anchors = &h.state().project.editable.anchors;
        let i = anchors.iter().position(|a| a.frame_id == "r00069").unwrap();
        ([anchors[i].pose.x, anchors[i].pose.y], i)
    };
    // (The panel's scrolling animates: wait for it to stop before clicking.)
    h.get_by_label("r00069").scroll_to_me();
    h.run_steps(30);
    h.get_by_label("r00069").click();
    h.run_steps(3);
    let s = h.state();
    assert_eq!(s.level, l2, "selecting an L2 anchor shows L2");
    assert_eq!(s.selection, Some(Selection::Anchor(anchor)));
    assert_eq!(s.view.centre_in_world, at, "and centres on it");
    assert!(
        s.notifications
            .iter()
            .any(|n| n.text.contains("showing level L2")),
        "the switch is said"
    );
    // The Initial pose tool refuses to put q00000, an L2 query, on the L1 map.
    let q00000 = {
        let survey = h.state().survey.clone().unwrap();
        survey
            .frames
            .iter()
            .position(|f| f.frame_id == "q00000")
            .unwrap()
    };
    {
        let s = h.state_mut();
        s.level = l1;
        s.initial_pose_frame = Some(q00000);
    }
    h.get_by_label("Initial pose").click();
    h.run_steps(3);
    let c = canvas_centre(&h);
    click_at(&mut h, c);
    h.run_steps(3);
    let s = h.state();
    assert!(
        !s.project.editable.initial_poses.contains_key("q00000"),
        "nothing placed across levels"
    );
    let refusal = s
        .notifications
        .iter()
        .rev()
        .find(|n| n.error)
        .expect("the refusal is said");
    assert!(
        refusal
            .text
            .contains("query q00000 is on level L2, the map shows L1"),
        "{}",
        refusal.text
    );
    picture(&mut h, "studio-level-refusal", Region::Window);
    // On its own level it is placed.
    h.state_mut().level = l2;
    h.run_steps(3);
    click_at(&mut h, c);
    h.run_steps(3);
    assert!(
        h.state()
            .project
            .editable
            .initial_poses
            .contains_key("q00000")
    );
}

#[test]
fn work_and_view_are_restored_after_a_restart_and_recent_lists_projects() {
    use timtam_studio::studio::project::{EditKind, Run, Verdict, VerdictKind};
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let l2 = level_index(&h, "L2");
    {
        let s = h.state_mut();
        s.project.runs.push(Run {
            name: "Run 1".into(),
            params: s.project.editable.params.clone(),
            results: Vec::new(),
            skipped: Vec::new(),
            verdicts: Default::default(),
        });
        s.edit(EditKind::Verdicts, "Verdict", |e| {
            e.verdicts.entry(0).or_default().insert(
                "q00003".into(),
                Verdict {
                    kind: VerdictKind::NeedsResurvey,
                    note: "roof bolts replaced".into(),
                },
            );
            e.initial_poses.insert("q00003".into(), [4.0, 3.0, 0.5]);
        });
        s.level = l2;
        s.view.centre_in_world = [5.0, 6.0];
        s.view.metres_per_point = 0.03;
    }
    h.run_steps(2);
    // The window closes (eframe calls on_exit, which writes the session).
    h.state_mut().save_session(false);
    drop(h);

    // Started again with nothing named: the survey, its autosaved work and the view.
    let mut studio = Studio::new(Some(dir.path().to_path_buf()));
    assert!(studio.restore_last_session(), "there was a session");
    let mut h = harness(studio);
    settle(&mut h);
    let s = h.state();
    assert_eq!(s.project.runs.len(), 1, "the run is back");
    assert_eq!(
        s.project.editable.verdicts[&0]["q00003"].note,
        "roof bolts replaced"
    );
    assert_eq!(s.project.editable.initial_poses["q00003"], [4.0, 3.0, 0.5]);
    assert_eq!(s.level, l2, "on the level it was left on");
    assert_eq!(s.view.centre_in_world, [5.0, 6.0]);
    assert!((s.view.metres_per_point - 0.03).abs() < 1e-12);
    assert!(
        s.notifications.iter().any(|n| n
            .text
            .contains("restored the autosaved work on this survey: 1 runs, 1 verdicts")),
        "the restore is said"
    );
    h.get_by_label("Runs").click();
    h.run_steps(4);
    assert!(h.query_by_label_contains("No run yet").is_none());
    picture(&mut h, "studio-restored", Region::Window);

    // A project saved to its own file is listed in File ▸ Recent as a project, and
    // reopened next time.
    let file = dir.path().join("shift.timtam.json");
    h.state_mut().save_project(Some(file.clone()));
    h.state_mut().save_session(false);
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Recent").hover();
    h.run_steps(3);
    let listed = format!("project  {}", file.canonicalize().unwrap().display());
    assert!(h.query_by_label(&listed).is_some(), "{listed} in Recent");
    drop(h);
    let mut studio = Studio::new(Some(dir.path().to_path_buf()));
    assert!(studio.restore_last_session());
    assert_eq!(studio.project_path.as_deref(), Some(file.as_path()));
}

#[test]
fn a_file_dialog_that_cannot_open_is_reported_and_the_studios_own_picker_takes_over() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    // A system dialog cancelled by the user (it stayed open a while): nothing happens.
    h.state_mut().system_dialog = |_| {
        std::thread::sleep(Duration::from_millis(450));
        None
    };
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Open survey…").click();
    h.run_steps(2);
    assert!(h.state().file_picker.is_none());
    assert!(!h.state().notifications.iter().any(|n| n.error));
    // No portal: rfd answers at once with nothing.
    h.state_mut().system_dialog = |_| None;
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Open survey…").click();
    h.run_steps(4);
    let said = "the system file dialog did not open";
    assert!(
        h.state()
            .notifications
            .iter()
            .any(|n| n.error && n.text.contains(said)),
        "said in Messages"
    );
    assert!(
        h.state().file_picker.is_some(),
        "the studio's picker is open"
    );
    // The picker opens by the open survey: its folder is listed.
    h.get_by_label("sample-survey/");
    let assets = h.state().file_picker.as_ref().unwrap().dir.clone();
    // The picture shows a folder of the same path on every machine.
    let shown = std::env::temp_dir().join("timtam-file-picker-picture");
    for sub in ["mine-2026-11-02", "mine-2026-12-14"] {
        std::fs::create_dir_all(shown.join(sub)).unwrap();
    }
    std::fs::write(shown.join("notes.txt"), "").unwrap();
    h.state_mut().file_picker.as_mut().unwrap().enter(shown);
    h.run_steps(2);
    picture(&mut h, "studio-file-picker", Region::Window);
    h.state_mut().file_picker.as_mut().unwrap().enter(assets);
    h.run_steps(2);
    // The toast and the Messages window both say it.
    h.get_by_label("View").click();
    h.run_steps(2);
    h.get_by_label("Messages").click();
    h.run_steps(3);
    assert!(h.get_all_by_label_contains(said).count() >= 2);
    // Into the sample's folder, and choose it.
    h.get_by_label("sample-survey/").click();
    h.run_steps(2);
    assert!(
        h.state()
            .file_picker
            .as_ref()
            .unwrap()
            .dir
            .ends_with("sample-survey")
    );
    h.get_by_label("Choose this folder").click();
    h.run_steps(2);
    assert!(h.state().file_picker.is_none());
    settle(&mut h);
    let survey = h.state().project.survey.clone().unwrap();
    assert!(survey.ends_with("sample-survey"), "{}", survey.display());
    assert!(h.state().survey.is_some(), "the chosen survey opened");
    // From now on the studio's picker is used at once.
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Open project…").click();
    h.run_steps(2);
    let picker = h.state().file_picker.clone().expect("the picker opened");
    assert_eq!(picker.request.title, "Open a project");
    assert_eq!(
        picker.choice(),
        Err("choose a file".into()),
        "no file chosen yet"
    );
}

/// The frames the shown map holds, and the timeline slider's value.
fn timeline_reading(h: &Harness<'static, Studio>) -> (usize, usize) {
    let s = h.state();
    let shown = s
        .building
        .as_ref()
        .map_or(s.map.frames_done, |b| b.frames_done);
    // The label says it too.
    let said = format!("showing the mosaic after frame {shown} of");
    assert!(h.get_all_by_label_contains(&said).count() > 0, "{said}");
    let slider = h
        .get_all_by_label("frames in the mosaic")
        .find_map(|n| n.accesskit_node().numeric_value())
        .expect("the slider's value") as usize;
    (shown, slider)
}

#[test]
fn play_replays_one_build_with_the_slider_on_the_frame_shown_and_pause_holds_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let total = h.state().map.frames_total;
    let started = h.state().builds_started;
    h.get_by_label("Play").click();
    let mut last = 0;
    let mut paused_at = None;
    for step in 0..20_000 {
        h.step();
        std::thread::sleep(Duration::from_millis(1));
        let (shown, slider) = timeline_reading(&h);
        let replaying = h.state().building.is_some();
        if replaying {
            assert!(
                shown >= last,
                "the replay never goes back ({last} then {shown})"
            );
            assert_eq!(slider, shown, "the slider says what the map shows");
            last = shown;
        }
        if replaying && paused_at.is_none() && shown >= total / 2 {
            h.get_by_label("Pause").click();
            // The frame that takes the click may let the build one step further (the
            // timeline advances before the panel sees the click); from then on the
            // allowance is frozen.
            h.step();
            let pace = |h: &Harness<'static, Studio>| {
                h.state()
                    .timeline
                    .pace
                    .as_ref()
                    .map_or(0, |p| p.load(std::sync::atomic::Ordering::Relaxed))
            };
            let (at_pause, allowed) = (timeline_reading(&h).0, pace(&h));
            let step_frames = (total / 240).max(1);
            assert!(
                allowed <= at_pause + 2 * step_frames,
                "let through {allowed} with {at_pause} drawn"
            );
            // The frames already let through may still arrive; then nothing more.
            let start = Instant::now();
            while timeline_reading(&h).0 < allowed {
                h.step();
                std::thread::sleep(Duration::from_millis(2));
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "the frames let through arrive"
                );
            }
            let held = timeline_reading(&h).0;
            assert_eq!(held, allowed, "paused at {shown}, held at {held}");
            assert_eq!(pace(&h), allowed, "paused: the allowance is frozen");
            for _ in 0..40 {
                h.step();
                std::thread::sleep(Duration::from_millis(2));
            }
            assert_eq!(timeline_reading(&h).0, held, "paused: no frame is added");
            // The slider moved on while paused: the same build goes on to there.
            let to = total * 3 / 4;
            h.get_all_by_label("frames in the mosaic")
                .find(|n| n.accesskit_node().numeric_value().is_some())
                .unwrap()
                .set_value_accesskit(to as f64);
            let start = Instant::now();
            while timeline_reading(&h).0 < to {
                h.step();
                std::thread::sleep(Duration::from_millis(2));
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "it went on to {to}"
                );
            }
            h.run_steps(3);
            assert_eq!(timeline_reading(&h), (to, to), "and stops there");
            picture(&mut h, "studio-timeline-replay", Region::Window);
            paused_at = Some(held);
            h.get_by_label("Play").click();
        }
        if paused_at.is_some() && !h.state().timeline.playing && !h.state().jobs.any_running() {
            break;
        }
        assert!(step < 19_999, "the replay did not finish");
    }
    settle(&mut h);
    let s = h.state();
    assert_eq!(
        s.map.frames_done, total,
        "the replay ends with the whole map"
    );
    assert_eq!(
        s.builds_started,
        started + 1,
        "one build, stepped on, not a rebuild per step"
    );
}

/// The sample's mine a week later (day 2 of the same simulation, no anchors, JPEG),
/// simulated once for the tests that add it as a later run and copied into `folder`
/// (a fixed folder: the snapshots show no temporary path).
fn sample_a_week_later(folder: &'static str) -> &'static Path {
    static DAY2: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let simulated = DAY2.get_or_init(|| {
        let day2 = Path::new(env!("CARGO_TARGET_TMPDIR")).join("studio-day2");
        let config = timtam_core::simulate::SimConfig {
            seed: 1,
            length_m: 30.0,
            day: 2,
            image_format: timtam_core::simulate::ImageFormat::Jpeg,
            jpeg_quality: 85,
            ..Default::default()
        };
        timtam_core::simulate::simulate(&config, &day2).expect("simulates");
        day2
    });
    let day2 = Path::new(folder);
    let _ = std::fs::remove_dir_all(day2);
    copy_dir(simulated, day2);
    day2
}

#[test]
fn a_later_run_registers_its_change_is_listed_and_its_automatic_anchors_are_reviewed() {
    // The sample's mine a week later, in a fixed folder: the snapshot shows no
    // temporary path.
    let day2 = sample_a_week_later("/tmp/timtam-studio-day2");
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    let single_frames = h.state().map.frames_total;
    h.state_mut().add_map_run(day2);
    settle(&mut h);
    let automatic = |h: &Harness<'static, Studio>| {
        h.state()
            .map_run_outcome(0)
            .map(|o| (o.registered, o.anchors.automatic))
    };
    let (registered, before) = automatic(&h).expect("built");
    assert!(registered && before >= 20, "{before} automatic anchors");
    assert!(
        h.state().map.frames_total > single_frames,
        "the run's frames are in the map: {} against {single_frames}",
        h.state().map.frames_total
    );
    h.get_by_label("registered");
    h.get_by_label("Changes (1)");
    h.get_by_label_contains("The timeline replays the survey's own build");
    // A click on the change shows it: its level, centred.
    let change = h.state().map_runs.outcome.as_ref().unwrap().1[0].clone();
    h.get_by_label_contains("1: level L1, run 2").click();
    h.run_steps(4);
    assert_eq!(h.state().level_name().as_deref(), Some("L1"));
    let centre = h.state().view.centre_in_world;
    assert!(
        (centre[0] - change.centre()[0]).abs() < 0.01
            && (centre[1] - change.centre()[1]).abs() < 0.01,
        "{centre:?}"
    );
    picture(&mut h, "studio-map-runs", Region::Area("map_runs"));
    h.state_mut().map_runs.show = false;
    h.state_mut().view.metres_per_point = 0.006;
    h.run_steps(4);
    picture(&mut h, "studio-change", Region::Canvas);
    h.state_mut().map_runs.show = true;
    h.run_steps(4);
    // Reject an automatic anchor: the run registers again without it.
    h.get_all_by_label("Reject").next().unwrap().click();
    h.run_steps(4);
    assert_eq!(
        h.state().project.editable.map_runs[0]
            .rejected_automatic
            .len(),
        1
    );
    settle(&mut h);
    assert_eq!(automatic(&h), Some((true, before - 1)));
    h.get_by_label("Restore");
    // Undo brings it back.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert!(
        h.state().project.editable.map_runs[0]
            .rejected_automatic
            .is_empty()
    );
    settle(&mut h);
    assert_eq!(automatic(&h), Some((true, before)));
    // The survey's own reviews hold in the map of runs: an edge rejected there is left
    // out of its solve.
    let edge = h.state().poses.as_ref().unwrap().edges[0].clone();
    h.state_mut().edit(
        timtam_studio::studio::project::EditKind::Edges,
        "Reject edge",
        |e| {
            e.edge_reviews
                .push(timtam_studio::studio::project::EdgeReviewEntry {
                    kind: edge.kind,
                    from: edge.from.clone(),
                    to: edge.to.clone(),
                    review: timtam_core::anchors::EdgeReview::Rejected,
                })
        },
    );
    settle(&mut h);
    let survey_run = &h.state().map_runs.outcome.as_ref().unwrap().0[0];
    let reviewed = survey_run
        .poses
        .as_ref()
        .unwrap()
        .edges
        .iter()
        .find(|e| (e.kind, &e.from, &e.to) == (edge.kind, &edge.from, &edge.to));
    assert_eq!(
        reviewed.and_then(|e| e.review),
        Some(timtam_core::anchors::EdgeReview::Rejected)
    );
    // Hidden, the run leaves the map: the survey's own again.
    h.state_mut().edit(
        timtam_studio::studio::project::EditKind::MapRuns,
        "Hide run from the map",
        |e| e.map_runs[0].shown = false,
    );
    settle(&mut h);
    assert_eq!(h.state().map.frames_total, single_frames);
    assert!(h.state().map_runs.outcome.is_none());
}

#[test]
fn a_run_without_coarse_estimates_registers_from_a_start_placed_by_hand() {
    // The sample's mine a week later, its coarse columns blanked: nothing says where
    // the run is, so it is left out until the operator places its first frame.
    let day2 = sample_a_week_later("/tmp/timtam-studio-day2-placed");
    let frames_csv = day2.join("frames.csv");
    let text = std::fs::read_to_string(&frames_csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let coarse: Vec<usize> = (0..header.len())
        .filter(|&k| header[k].starts_with("coarse_"))
        .collect();
    assert_eq!(coarse.len(), 6, "{header:?}");
    let blanked: String = text
        .lines()
        .enumerate()
        .map(|(n, line)| {
            let mut fields: Vec<&str> = line.split(',').collect();
            if n > 0 {
                for &k in &coarse {
                    fields[k] = "";
                }
            }
            fields.join(",") + "\n"
        })
        .collect();
    std::fs::write(&frames_csv, blanked).unwrap();
    let survey = timtam_core::Survey::load(day2).unwrap();
    let first = timtam_core::runs::start_frame(&survey).unwrap().clone();
    assert_eq!(first.frame_id, "d2r00000");
    let truth = first.gt.unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut h = opened(dir.path());
    h.state_mut().add_map_run(day2);
    settle(&mut h);
    let outcome = |h: &Harness<'static, Studio>| {
        h.state()
            .map_run_outcome(0)
            .map(|o| (o.placed, o.registered, o.anchors.automatic))
    };
    assert_eq!(outcome(&h), Some((false, false, 0)), "left out at first");
    h.get_by_label("left out");
    // Place its start: the window's button arms the Initial pose tool for the run.
    h.get_by_label("Place…").click();
    h.run_steps(4);
    assert_eq!(h.state().map_runs.placing_start, Some(0));
    assert_eq!(
        h.state().tool,
        timtam_studio::studio::canvas::Tool::InitialPose
    );
    h.get_by_label_contains("Placing the start of run 2");
    h.state_mut().map_runs.show = false;
    h.state_mut().view.centre_in_world = [truth.x, truth.y];
    h.state_mut().view.metres_per_point = 0.005;
    h.run_steps(4);
    // Pressed where the frame is and dragged along its heading (a hand placement is a
    // few centimetres and a degree out; the registration's window takes that).
    let c = canvas_centre(&h);
    let heading = egui::vec2(truth.theta.cos() as f32, -truth.theta.sin() as f32);
    drag(&mut h, c + egui::vec2(2.0, 1.0), c + heading * 90.0);
    h.run_steps(4);
    let (frame_id, placed) = h.state().project.editable.map_runs[0]
        .initial_pose
        .clone()
        .expect("the run's start is set");
    assert_eq!(frame_id, "d2r00000");
    assert!(
        (placed[0] - truth.x).hypot(placed[1] - truth.y) < 0.03
            && (placed[2] - truth.theta).abs() < 0.03,
        "{placed:?} against {truth:?}"
    );
    assert_eq!(h.state().map_runs.placing_start, None);
    settle(&mut h);
    let (placed_in_map, registered, automatic) = outcome(&h).expect("built");
    assert!(
        placed_in_map && registered && automatic >= 20,
        "{automatic}"
    );
    let registration = h
        .state()
        .map_run_outcome(0)
        .unwrap()
        .registration
        .clone()
        .unwrap();
    assert_eq!(registration.frames[0].seed, "initial_pose");
    h.state_mut().view.metres_per_point = 0.006;
    h.run_steps(4);
    picture(&mut h, "studio-run-start", Region::Canvas);
    // Undo takes the start back.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(4);
    assert!(
        h.state().project.editable.map_runs[0]
            .initial_pose
            .is_none()
    );
    settle(&mut h);
    assert_eq!(outcome(&h), Some((false, false, 0)));
}

/// The sample survey with a mine grid and a plan: `control.csv` from four true
/// positions in a rotated grid with seven-digit northings, and `plan.dxf` drawing each
/// gallery's centreline and walls, its layers' kinds and levels given in `plan.json`.
fn sample_with_plan(folder: &Path) {
    use std::fmt::Write as _;
    let _ = std::fs::remove_dir_all(folder);
    copy_dir(&sample(), folder);
    let grid = timtam_core::plan::GridTransform {
        scale: 1.0,
        rotation_rad: 0.6135,
        e0: 478_123.456,
        n0: 7_012_345.678,
    };
    let survey = timtam_core::Survey::load(folder).unwrap();
    let reference: Vec<&timtam_core::Frame> = survey
        .frames
        .iter()
        .filter(|f| f.role == timtam_core::Role::Reference)
        .collect();
    let mut control = String::from("point_id,x,y,grid_e,grid_n,level\n");
    for (k, i) in [
        0,
        reference.len() / 3,
        2 * reference.len() / 3,
        reference.len() - 1,
    ]
    .into_iter()
    .enumerate()
    {
        let f = reference[i];
        let gt = f.gt.unwrap();
        let [e, n] = grid.grid_from_survey([gt.x, gt.y]);
        let level = f.level.clone().unwrap_or_default();
        writeln!(
            control,
            "CP{},{},{},{e:.4},{n:.4},{level}",
            k + 1,
            gt.x,
            gt.y
        )
        .unwrap();
    }
    std::fs::write(folder.join("control.csv"), control).unwrap();
    // Each gallery's centreline through its pose-graph nodes (the gallery's middle,
    // which the vehicle drives off by a few decimetres), walls at its half-width.
    let mut entities = String::new();
    let mut kinds = serde_json::Map::new();
    let graph = survey.graph.as_ref().unwrap();
    for gallery in &survey.galleries {
        let nodes: Vec<[f64; 2]> = graph
            .nodes
            .iter()
            .filter(|n| n.gallery.as_deref() == Some(gallery.gallery.as_str()))
            .map(|n| [n.position[0], n.position[1]])
            .collect();
        let level = match gallery.gallery.as_str() {
            "drift_1" | "crosscut_1" => Some("L1"),
            "drift_2" => Some("L2"),
            _ => None,
        };
        let polyline = |layer: &str, side: f64, out: &mut String| {
            writeln!(out, "0\nLWPOLYLINE\n8\n{layer}\n90\n{}\n70\n0", nodes.len()).unwrap();
            for (i, p) in nodes.iter().enumerate() {
                let (a, b) = (
                    nodes[i.saturating_sub(1)],
                    nodes[(i + 1).min(nodes.len() - 1)],
                );
                let heading = (b[1] - a[1]).atan2(b[0] - a[0]);
                let at = [p[0] - side * heading.sin(), p[1] + side * heading.cos()];
                let [e, n] = grid.grid_from_survey(at);
                writeln!(out, "10\n{e}\n20\n{n}").unwrap();
            }
        };
        let name = gallery.gallery.to_uppercase();
        let (cl, ribs) = (format!("{name}_CL"), format!("{name}_RIBS"));
        polyline(&cl, 0.0, &mut entities);
        polyline(&ribs, gallery.width_m / 2.0, &mut entities);
        polyline(&ribs, -gallery.width_m / 2.0, &mut entities);
        // The ramp between the levels is drawn on every level, as other.
        let (cl_kind, rib_kind) = if level.is_some() {
            ("centreline", "wall")
        } else {
            ("other", "other")
        };
        kinds.insert(cl, serde_json::json!({"kind": cl_kind, "level": level}));
        kinds.insert(ribs, serde_json::json!({"kind": rib_kind, "level": level}));
    }
    std::fs::write(
        folder.join("plan.dxf"),
        format!("0\nSECTION\n2\nENTITIES\n{entities}0\nTEXT\n8\nNOTES\n1\nD1\n0\nENDSEC\n0\nEOF\n"),
    )
    .unwrap();
    std::fs::write(
        folder.join("plan.json"),
        serde_json::json!({ "layers": kinds }).to_string(),
    )
    .unwrap();
}

#[test]
fn the_mine_plan_is_drawn_under_the_map_with_the_grid_s_control_points_and_offsets() {
    // A fixed folder: the snapshot shows no temporary path.
    let survey = Path::new("/tmp/timtam-studio-plan");
    sample_with_plan(survey);
    let dir = tempfile::tempdir().unwrap();
    let mut h = opened_at(dir.path(), survey);
    let start = Instant::now();
    while h.state().mine_plan.check.is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the plan did not load"
        );
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
    for n in h.state_mut().notifications.iter_mut() {
        n.at -= Duration::from_secs(60);
    }
    let grid = h.state().mine_plan.grid.clone().expect("a grid");
    assert_eq!(grid.control.len(), 4);
    assert!(grid.rms_m < 1e-3 && (grid.transform.rotation_rad - 0.6135).abs() < 1e-5);
    let check = h.state().mine_plan.check.clone().unwrap();
    // The vehicle drives a few decimetres off the galleries' middles, inside them.
    assert_eq!(check.trajectory.frames, 111);
    let t = &check.trajectory;
    assert!(
        t.rmse_m > 0.1 && t.rmse_m < 1.0 && t.max_abs_offset_m < 2.5,
        "{t:?}"
    );
    assert!(check.off_plan.is_empty());
    h.get_by_label_contains("Against the centrelines");
    h.get_by_label_contains("Grid: scale");
    // A control point's row centres the map on it.
    let cp2 = h.state().survey.as_ref().unwrap().control[1].clone();
    h.get_by_label("CP2").click_accesskit();
    h.run_steps(3);
    assert_eq!(h.state().view.centre_in_world, cp2.point_in_survey);
    // The cursor's readout in the grid.
    let at = canvas_centre(&h);
    let world = {
        let s = h.state();
        let rect = h.get_by_label("Map canvas").rect();
        s.view.world_from_screen(rect, at)
    };
    let [e, n] = h.state().mine_plan.in_grid(world).unwrap();
    assert!(n > 7_000_000.0 && e > 478_000.0);
    h.state_mut().view.metres_per_point = 0.02;
    h.run_steps(2);
    h.get_by_label_contains("Against the centrelines")
        .scroll_to_me();
    h.run_steps(20);
    h.hover_at(at);
    h.run_steps(3);
    picture(&mut h, "studio-plan", Region::Window);
    // A DXF dropped on the window replaces the plan (and shows it again).
    h.state_mut().mine_plan.style.visible = false;
    let other = survey.join("other.dxf");
    std::fs::write(
        &other,
        "0\nSECTION\n2\nENTITIES\n0\nLINE\n8\nDRIVE_CL\n10\n478120\n20\n7012340\n11\n478160\n21\n7012370\n0\nENDSEC\n0\nEOF\n",
    )
    .unwrap();
    h.input_mut()
        .dropped_files
        .push(std::sync::Arc::new(Dropped(other.clone())));
    let start = Instant::now();
    while h
        .state()
        .mine_plan
        .plan
        .as_ref()
        .is_none_or(|p| p.lines.len() != 1)
    {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the dropped plan did not load"
        );
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(h.state().mine_plan.style.visible);
    assert_eq!(h.state().project.plan.as_deref(), Some(other.as_path()));
    h.run_steps(2);
    // File ▸ Open plan… is in the menu.
    h.get_by_label("File").click();
    h.run_steps(2);
    // The menu's item beside the panel's button.
    assert_eq!(h.get_all_by_label("Open plan…").count(), 2);
}

#[test]
fn the_first_look_is_the_guessed_map_and_the_registered_map_replaces_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut studio = Studio::new(Some(dir.path().to_path_buf()));
    // The defaults: registration on, nothing registered yet in this session.
    studio.open(&sample());
    let mut h = harness(studio);
    let start = Instant::now();
    let registering = |h: &Harness<'static, Studio>| {
        h.state()
            .jobs
            .is_running(timtam_studio::studio::jobs::JobKind::Build)
    };
    // The map is on the canvas while the build still runs: the first look, at the
    // poses odometry and anchors give, with no registration edge.
    loop {
        h.step();
        if !h.state().map.levels.is_empty() && registering(&h) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no first look before the build ended"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let registered_edges = |h: &Harness<'static, Studio>| {
        h.state().poses.as_ref().map_or(0, |p| {
            p.edges
                .iter()
                .filter(|e| e.kind == timtam_core::anchors::EdgeKind::Registration)
                .count()
        })
    };
    assert_eq!(registered_edges(&h), 0, "the first look is not registered");
    settle(&mut h);
    // Then the registered map, fitted to the view like the first look.
    assert!(registered_edges(&h) > 100, "{}", registered_edges(&h));
    assert_eq!(h.state().map.frames_done, h.state().map.frames_total);
    assert!(!h.state().fit_pending);
}
