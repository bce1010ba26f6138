//! The studio, driven headlessly through its real UI (egui_kittest, wgpu): the views
//! that matter rendered as snapshots (refreshed with `UPDATE_SNAPSHOTS=1`; the same run
//! writes the PNGs the README shows into `screenshots/`), and the main interactions
//! driven by their labels.

use egui::accesskit::Role;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use timtam_studio::studio::Studio;

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey")
}

fn screenshots() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../screenshots")
}

fn harness(studio: Studio) -> Harness<'static, Studio> {
    Harness::builder()
        .with_size(egui::Vec2::new(1400.0, 860.0))
        .wgpu()
        .build_ui_state(|ui, studio: &mut Studio| studio.ui(ui), studio)
}

/// A studio on the sample survey with its own config folder, every job finished.
fn opened(dir: &Path) -> Harness<'static, Studio> {
    let mut studio = Studio::new(Some(dir.to_path_buf()));
    studio.open(&sample());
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
        assert!(start.elapsed() < Duration::from_secs(120), "jobs did not finish");
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the notifications' toasts fade from the pictures.
    for n in h.state_mut().notifications.iter_mut() {
        n.at -= Duration::from_secs(60);
    }
    h.run_steps(3);
}

/// Renders the current frame into `screenshots/NAME.png` and checks it against the
/// stored snapshot.
fn picture(h: &mut Harness<'static, Studio>, name: &str) {
    let image = h.render().expect("renders");
    image
        .save(screenshots().join(format!("{name}.png")))
        .expect("writes the screenshot");
    h.snapshot_options(
        name,
        &egui_kittest::SnapshotOptions::new()
            .threshold(2.0)
            .failed_pixel_count_threshold(4000),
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
    picture(&mut h, "studio-sample");
}
