//! The "Runs of the map" window: the survey and its later runs, what became of each
//! (placed by its anchors, registered with automatic anchors, or left out and why), a
//! run shown or hidden in the map, each registered run's automatic anchors to review,
//! and the changes found, each a click from the map.

use super::super::focus::Place;
use super::super::{Studio, style};
use crate::studio::dialogs::Purpose;
use egui::RichText;

pub fn map_runs_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let mut open = studio.map_runs.show;
    egui::Window::new("Runs of the map")
        .id(egui::Id::unique("map_runs"))
        .open(&mut open)
        .default_width(620.0)
        .default_pos(egui::pos2(120.0, 120.0))
        .show(ctx, |ui| runs_list_ui(studio, ui));
    studio.map_runs.show = open;
}

fn runs_list_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        if ui.button("Add run…").clicked() {
            studio.choose_path(Purpose::AddRun);
        }
        ui.label(
            RichText::new("or drop a survey folder here while this window is open")
                .small()
                .weak(),
        );
    });
    if studio.project.editable.map_runs.is_empty() {
        ui.label("The map is built from the survey alone. A later run of the same mine, added here, is registered to its map, extends it and shows what changed.");
        return;
    }
    let building = studio.jobs.any_running();
    let outcomes = studio.map_runs.outcome.as_ref().map(|(r, _)| r.clone());
    egui::Grid::new("map_runs_grid")
        .striped(true)
        .num_columns(7)
        .show(ui, |ui| {
            for h in [
                "run",
                "survey",
                "frames",
                "anchors (manual / marker / automatic)",
                "in the map",
                "start",
                "",
            ] {
                ui.strong(h);
            }
            ui.end_row();
            if let Some(first) = outcomes.as_ref().and_then(|o| o.first()) {
                ui.label("1");
                ui.label(&first.name).on_hover_text(&first.survey);
                ui.label(first.frames_used.to_string());
                ui.label(anchors_text(first));
                ui.label(&first.message);
                ui.label("");
                ui.label("");
                ui.end_row();
            }
            let mut remove = None;
            let mut toggle = None;
            let mut start: Option<(usize, bool)> = None;
            let placing = studio.map_runs.placing_start;
            for (i, run) in studio.project.editable.map_runs.iter().enumerate() {
                let outcome = studio.map_run_outcome(i);
                ui.label((i + 2).to_string());
                let name = studio.map_runs.surveys.get(&run.survey).map_or_else(
                    || run.survey.display().to_string(),
                    |s| s.manifest.name.clone(),
                );
                ui.label(name)
                    .on_hover_text(run.survey.display().to_string());
                ui.label(outcome.map_or("–".into(), |o| o.frames_used.to_string()));
                ui.label(outcome.map_or("–".into(), anchors_text));
                let mut shown = run.shown;
                let unreadable = studio.map_runs.unreadable.get(&run.survey);
                let status = match outcome {
                    _ if !run.shown => RichText::new("hidden"),
                    _ if unreadable.is_some() => {
                        RichText::new("unreadable").color(style::MARKER_INCONSISTENT)
                    }
                    Some(o) if !o.placed => {
                        RichText::new("left out").color(style::MARKER_INCONSISTENT)
                    }
                    Some(o) if o.registered => {
                        RichText::new("registered").color(style::MARKER_USED)
                    }
                    Some(_) => RichText::new("placed by its anchors"),
                    None if building => RichText::new("building…"),
                    None => RichText::new("not built"),
                };
                ui.horizontal(|ui| {
                    if ui.checkbox(&mut shown, "").changed() {
                        toggle = Some(i);
                    }
                    let label = ui.label(status);
                    if let Some(why) = unreadable {
                        label.on_hover_text(why);
                    } else if let Some(o) = outcome {
                        label.on_hover_text(&o.message);
                    }
                });
                match &run.initial_pose {
                    _ if placing == Some(i) => {
                        ui.label(RichText::new("placing…").color(style::INITIAL_POSE));
                    }
                    Some((frame_id, p)) => {
                        ui.horizontal(|ui| {
                            ui.label(format!(
                                "({:.1}, {:.1}) {:.0}°",
                                p[0],
                                p[1],
                                p[2].to_degrees()
                            ))
                            .on_hover_text(format!(
                                "frame {frame_id} placed by hand: the registration starts from it"
                            ));
                            if ui.small_button("Clear").clicked() {
                                start = Some((i, false));
                            }
                        });
                    }
                    None => {
                        if ui
                            .small_button("Place…")
                            .on_hover_text(
                                "Place the run's first frame on the map by hand (for a run whose frames have no coarse estimates): press where it is, drag towards its heading",
                            )
                            .clicked()
                        {
                            start = Some((i, true));
                        }
                    }
                }
                if ui.small_button("Remove").clicked() {
                    remove = Some(i);
                }
                ui.end_row();
            }
            match start {
                Some((i, true)) => studio.begin_placing_run_start(i),
                Some((i, false)) => studio.clear_run_start(i),
                None => {}
            }
            if let Some(i) = toggle {
                let shown = !studio.project.editable.map_runs[i].shown;
                let label = if shown {
                    "Show run in the map"
                } else {
                    "Hide run from the map"
                };
                studio.edit(super::super::project::EditKind::MapRuns, label, |e| {
                    if let Some(r) = e.map_runs.get_mut(i) {
                        r.shown = shown;
                    }
                });
            }
            if let Some(i) = remove {
                studio.map_runs.placing_start = None;
                studio.edit(
                    super::super::project::EditKind::MapRuns,
                    "Remove run",
                    |e| {
                        if i < e.map_runs.len() {
                            e.map_runs.remove(i);
                        }
                    },
                );
            }
        });
    for (i, run) in studio.project.editable.map_runs.iter().enumerate() {
        if let Some(why) = studio.map_runs.unreadable.get(&run.survey) {
            ui.label(
                RichText::new(format!("run {}: {why}", i + 2)).color(style::MARKER_INCONSISTENT),
            );
        }
    }
    for i in 0..studio.project.editable.map_runs.len() {
        if let Some(o) = studio.map_run_outcome(i)
            && !o.placed
        {
            ui.label(
                RichText::new(format!("run {}: {}", i + 2, o.message))
                    .color(style::MARKER_INCONSISTENT),
            );
        }
    }
    automatic_anchors_ui(studio, ui);
    changes_ui(studio, ui);
}

fn anchors_text(o: &timtam_core::runs::RunOutcome) -> String {
    format!(
        "{} / {} / {}",
        o.anchors.manual, o.anchors.marker, o.anchors.automatic
    )
}

/// Each registered run's frames tried against the map: kept ones can be rejected,
/// rejected ones restored (undoable); a click on a frame shows it on the map.
fn automatic_anchors_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let mut action: Option<(usize, String, bool)> = None;
    let mut show: Option<Place> = None;
    for i in 0..studio.project.editable.map_runs.len() {
        let Some(outcome) = studio.map_run_outcome(i) else {
            continue;
        };
        let Some(registration) = outcome.registration.clone() else {
            continue;
        };
        let rejected = studio.project.editable.map_runs[i]
            .rejected_automatic
            .clone();
        let survey = studio
            .map_runs
            .surveys
            .get(&studio.project.editable.map_runs[i].survey)
            .cloned();
        ui.separator();
        egui::CollapsingHeader::new(format!(
            "Automatic anchors of run {} ({} of {} frames)",
            i + 2,
            outcome.anchors.automatic,
            registration.tried
        ))
        .id_salt(("automatic", i))
        .default_open(true)
        .show(ui, |ui| {
            egui::ScrollArea::vertical()
                .id_salt(("automatic_scroll", i))
                .max_height(180.0)
                .show(ui, |ui| {
                    egui::Grid::new(("automatic_grid", i))
                        .striped(true)
                        .show(ui, |ui| {
                            for f in registration.frames.iter().filter(|f| f.seed != "none") {
                                let is_rejected = rejected.contains(&f.frame_id);
                                if ui.link(&f.frame_id).clicked() {
                                    let level = survey
                                        .as_ref()
                                        .and_then(|s| {
                                            s.frames.iter().find(|x| x.frame_id == f.frame_id)
                                        })
                                        .map(|x| x.level.clone());
                                    show = Some(Place {
                                        level,
                                        at_in_world: Some([f.refined.x, f.refined.y]),
                                    });
                                }
                                ui.label(format!("conf {:.2}", f.confidence));
                                ui.label(f.seed);
                                if f.aligned {
                                    ui.label(format!("aligned ±{:.1} mm", f.sigma[0] * 1e3))
                                        .on_hover_text(
                                            "aligned again on the map's mosaic by the registration's direct engine; the anchor is known to this",
                                        );
                                } else {
                                    ui.label("");
                                }
                                if is_rejected {
                                    ui.label(
                                        RichText::new("rejected")
                                            .color(style::AUTOMATIC_ANCHOR_OUT),
                                    );
                                    if ui.small_button("Restore").clicked() {
                                        action = Some((i, f.frame_id.clone(), false));
                                    }
                                } else if f.anchor {
                                    ui.label(
                                        RichText::new("anchor").color(style::AUTOMATIC_ANCHOR),
                                    );
                                    if ui.small_button("Reject").clicked() {
                                        action = Some((i, f.frame_id.clone(), true));
                                    }
                                } else {
                                    ui.label(
                                        RichText::new(f.reason.clone().unwrap_or_default()).weak(),
                                    );
                                    ui.label("");
                                }
                                ui.end_row();
                            }
                        });
                });
        })
        .header_response
        .on_hover_text(format!(
            "registered in {:.1} s, {:.0} frames/s (the time varies with the machine and its load)",
            registration.seconds, registration.frames_per_s
        ));
    }
    if let Some((i, frame_id, reject)) = action {
        studio.review_automatic_anchor(i, &frame_id, reject);
    }
    if let Some(place) = show {
        studio.show_place(&place);
    }
}

/// The changes found between runs; a click centres the map on one.
fn changes_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some((_, changes)) = studio.map_runs.outcome.clone() else {
        return;
    };
    ui.separator();
    ui.strong(format!("Changes ({})", changes.len()));
    if changes.is_empty() {
        ui.label("The later runs see the ceiling as the map does.");
    }
    for (k, c) in changes.iter().enumerate() {
        ui.horizontal(|ui| {
            let (swatch, _) = ui.allocate_exact_size(egui::vec2(10.0, 10.0), egui::Sense::hover());
            ui.painter().rect_filled(swatch, 0.0, style::CHANGE);
            let text = format!(
                "{}: level {}, run {}, {:.2} m² at ({:.1}, {:.1})",
                k + 1,
                c.level.as_deref().unwrap_or("(single)"),
                c.run + 1,
                c.area_m2,
                c.centre()[0],
                c.centre()[1]
            );
            if ui.link(text).clicked() {
                studio.show_place(&Place {
                    level: Some(c.level.clone()),
                    at_in_world: Some(c.centre()),
                });
            }
        });
    }
}
