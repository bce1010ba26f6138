//! `timtam bench studio` and `timtam bench edit`: the studio headless (no GPU): its UI
//! thread's cost per frame on a long map, and the time from an edit to the re-solved map.

use anyhow::{Context, Result};
use std::time::Instant;

/// The studio's per-frame cost on a long map, without a GPU: the UI pass, texture
/// creation and tessellation (what the UI thread does each frame), with the whole map
/// in view and zoomed in, and while panning.
pub fn studio(length_m: f64, frames: usize) -> Result<()> {
    use crate::studio::Studio;
    let dir = std::env::temp_dir().join(format!("timtam-bench-studio-{length_m:.0}m"));
    if !dir.join("survey.json").exists() {
        eprintln!(
            "simulating a {length_m} m mine into {} (once)",
            dir.display()
        );
        let config = timtam_core::simulate::SimConfig {
            length_m,
            image_format: timtam_core::simulate::ImageFormat::Jpeg,
            ..Default::default()
        };
        timtam_core::simulate::simulate(&config, &dir)
            .with_context(|| format!("simulating into {}", dir.display()))?;
    }
    let mut studio = Studio::new(None);
    studio.open(&dir);
    let ctx = egui::Context::default();
    let size = egui::vec2(1400.0, 860.0);
    let input = |events: Vec<egui::Event>| egui::RawInput {
        screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, size)),
        events,
        ..Default::default()
    };
    let start = Instant::now();
    while studio.map.levels.is_empty() || studio.jobs.any_running() {
        let mut out = ctx.run_ui(input(vec![]), |ui| studio.ui(ui));
        // No GPU here: the texture uploads are made, then dropped.
        out.textures_delta.clear();
        let _ = ctx.tessellate(out.shapes, out.pixels_per_point);
        std::thread::sleep(std::time::Duration::from_millis(20));
        anyhow::ensure!(start.elapsed().as_secs() < 600, "the build did not finish");
    }
    let tiles: usize = studio.map.levels.iter().map(|l| l.tiles.len()).sum();
    eprintln!(
        "{} reference frames, {tiles} tiles, built in the studio in {:.1} s",
        studio.map.frames_done,
        start.elapsed().as_secs_f64()
    );
    // Each measured frame: `before` changes the view, then one full UI pass and its
    // tessellation. The first frame of a view includes making its textures.
    let measure = |label: &str, studio: &mut Studio, before: &dyn Fn(&mut Studio, usize)| {
        let mut times = Vec::new();
        for k in 0..frames.max(2) {
            before(studio, k);
            let t = Instant::now();
            let mut out = ctx.run_ui(
                input(vec![egui::Event::PointerMoved(egui::pos2(500.0, 430.0))]),
                |ui| studio.ui(ui),
            );
            out.textures_delta.clear();
            std::hint::black_box(ctx.tessellate(out.shapes, out.pixels_per_point));
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let Some(s) = timtam_core::evaluate::Stats::of(&times[1..]) else {
            return;
        };
        println!(
            "{label:<40} first frame {:7.1} ms, then median {:5.2} ms, p95 {:5.2} ms, max {:5.2} ms",
            times[0],
            s.median,
            s.p95,
            times[1..].iter().copied().fold(0.0, f64::max)
        );
    };
    studio.fit_pending = true;
    measure("whole map in view (fit)", &mut studio, &|_, _| {});
    measure("zoomed in, 1 cm a point", &mut studio, &|s, k| {
        if k == 0 {
            s.view.metres_per_point = 0.01;
        }
    });
    measure(
        "panning 0.5 m a frame at 1 cm a point",
        &mut studio,
        &|s, _| {
            s.view.centre_in_world[0] += 0.5;
        },
    );
    measure(
        "panning 10 m a frame at 10 cm a point",
        &mut studio,
        &|s, k| {
            if k == 0 {
                s.view.metres_per_point = 0.1;
            }
            s.view.centre_in_world[0] += 10.0;
        },
    );
    Ok(())
}

/// `timtam bench edit`: in the studio (headless, no GPU, as `bench studio`), the time
/// from an anchor moved by 2 mm to the re-solved map on the canvas (the build job done),
/// `moves` times after the first build; the first look's time beside it.
pub fn edit(survey: &std::path::Path, moves: usize) -> Result<()> {
    use crate::studio::Studio;
    use crate::studio::project::EditKind;
    let mut studio = Studio::new(None);
    studio.open(survey);
    let ctx = egui::Context::default();
    let input = egui::RawInput {
        screen_rect: Some(egui::Rect::from_min_size(
            egui::Pos2::ZERO,
            egui::vec2(1400.0, 860.0),
        )),
        ..Default::default()
    };
    let frame = |studio: &mut Studio| {
        let mut out = ctx.run_ui(input.clone(), |ui| studio.ui(ui));
        out.textures_delta.clear();
        let _ = ctx.tessellate(out.shapes, out.pixels_per_point);
    };
    let start = Instant::now();
    let mut first_look = None;
    while studio.map.levels.is_empty() || studio.jobs.any_running() {
        frame(&mut studio);
        if first_look.is_none() && !studio.map.levels.is_empty() {
            first_look = Some(start.elapsed().as_secs_f64());
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
        anyhow::ensure!(start.elapsed().as_secs() < 600, "the build did not finish");
    }
    let built = start.elapsed().as_secs_f64();
    anyhow::ensure!(
        !studio.project.editable.anchors.is_empty(),
        "{} has no anchor to move",
        survey.display()
    );
    let mut times = Vec::new();
    for k in 0..moves.max(1) {
        let t = Instant::now();
        studio.edit(EditKind::Anchors, "Move anchor", |e| {
            e.anchors[0].pose.x += if k % 2 == 0 { 0.002 } else { -0.002 };
        });
        while studio.jobs.any_running() {
            frame(&mut studio);
            std::thread::sleep(std::time::Duration::from_millis(2));
            anyhow::ensure!(t.elapsed().as_secs() < 600, "the rebuild did not finish");
        }
        frame(&mut studio);
        times.push(t.elapsed().as_secs_f64());
    }
    let Some(s) = timtam_core::evaluate::Stats::of(&times) else {
        anyhow::bail!("nothing was timed");
    };
    println!(
        "{}: first look {:.2} s, registered map {built:.2} s after opening; an anchor moved by 2 mm: the re-solved map in {:.3} s median, {:.3} s max over {} moves",
        survey.display(),
        first_look.unwrap_or(built),
        s.median,
        times.iter().copied().fold(0.0, f64::max),
        times.len()
    );
    Ok(())
}
