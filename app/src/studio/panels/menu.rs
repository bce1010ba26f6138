//! The menu bar (File, Edit, View, tools, jobs with progress and cancel) and the
//! status bar.

use super::super::canvas::Tool;
use super::super::dialogs::{DialogBackend, Purpose};
use super::super::{Studio, style};
use egui::RichText;

pub fn top_bar_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::top("top_bar").show(ui, |ui| {
        ui.horizontal_wrapped(|ui| {
            file_menu_ui(studio, ui);
            ui.menu_button("Edit", |ui| {
                let undo = studio.history.can_undo().map(|s| format!("Undo {s}"));
                if ui
                    .add_enabled(
                        undo.is_some(),
                        egui::Button::new(undo.unwrap_or("Undo".into())),
                    )
                    .clicked()
                {
                    studio.undo();
                }
                let redo = studio.history.can_redo().map(|s| format!("Redo {s}"));
                if ui
                    .add_enabled(
                        redo.is_some(),
                        egui::Button::new(redo.unwrap_or("Redo".into())),
                    )
                    .clicked()
                {
                    studio.redo();
                }
            });
            ui.menu_button("View", |ui| {
                if ui.button("Fit map (F)").clicked() {
                    studio.fit_pending = true;
                }
                if ui.button("Messages").clicked() {
                    studio.show_messages = true;
                }
                if ui.button("Survey problems").clicked() {
                    studio.show_problems = true;
                }
                if ui.button("Runs of the map").clicked() {
                    studio.map_runs.show = true;
                }
                ui.separator();
                let mut builtin = studio.dialog_backend == DialogBackend::Builtin;
                if ui
                    .checkbox(&mut builtin, "The studio's own file picker")
                    .on_hover_text(
                        "instead of the system's dialog (which needs xdg-desktop-portal)",
                    )
                    .changed()
                {
                    studio.dialog_backend = if builtin {
                        DialogBackend::Builtin
                    } else {
                        DialogBackend::System
                    };
                }
            });
            ui.separator();
            for tool in Tool::ALL {
                if ui
                    .selectable_label(studio.tool == tool, tool.label())
                    .on_hover_text(tool.hint())
                    .clicked()
                {
                    studio.tool = tool;
                    // Another tool, or the tool chosen again: no run's start is armed.
                    studio.map_runs.placing_start = None;
                }
            }
            ui.separator();
            if ui
                .button("Fit")
                .on_hover_text("Fit the map in view (F)")
                .clicked()
            {
                studio.fit_pending = true;
            }
            if ui
                .add_enabled(
                    studio.history.can_undo().is_some(),
                    egui::Button::new("Undo"),
                )
                .on_hover_text("Ctrl+Z")
                .clicked()
            {
                studio.undo();
            }
            if ui
                .add_enabled(
                    studio.history.can_redo().is_some(),
                    egui::Button::new("Redo"),
                )
                .on_hover_text("Ctrl+Shift+Z")
                .clicked()
            {
                studio.redo();
            }
            ui.separator();
            jobs_ui(studio, ui);
        });
    });
}

pub(super) fn file_menu_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.menu_button("File", |ui| {
        if ui.button("Open survey…").clicked() {
            studio.choose_path(Purpose::OpenSurvey);
        }
        if ui.button("Open project…").clicked() {
            studio.choose_path(Purpose::OpenProject);
        }
        if ui
            .add_enabled(studio.survey.is_some(), egui::Button::new("Add run…"))
            .on_hover_text("a later survey of the same mine: registered to the map, extends it, shows what changed")
            .clicked()
        {
            studio.choose_path(Purpose::AddRun);
        }
        if ui
            .button("Open plan…")
            .on_hover_text("the mine plan as ASCII DXF in the mine grid (control.csv places it)")
            .clicked()
        {
            studio.choose_path(Purpose::OpenPlan);
        }
        ui.menu_button("Recent", |ui| {
            if studio.recent.paths.is_empty() {
                ui.label("(none yet)");
            }
            for path in studio.recent.paths.clone() {
                let kind = if path.is_dir() { "survey" } else { "project" };
                if ui.button(format!("{kind}  {}", path.display())).clicked() {
                    studio.open(&path);
                }
            }
        });
        ui.separator();
        if ui
            .add_enabled(
                studio.project_path.is_some(),
                egui::Button::new("Save project"),
            )
            .clicked()
        {
            studio.save_project(None);
        }
        if ui.button("Save project as…").clicked() {
            studio.choose_path(Purpose::SaveProjectAs);
        }
        ui.separator();
        if ui
            .add_enabled(
                studio.survey.is_some(),
                egui::Button::new("Export map layers…"),
            )
            .on_hover_text("mosaic, validity and weight PNGs with world files, map.json")
            .clicked()
        {
            studio.choose_path(Purpose::ExportLayers);
        }
        let has_survey = studio.survey.is_some();
        if ui
            .add_enabled(has_survey, egui::Button::new("Export to Rerun…"))
            .on_hover_text("mosaic layers, trajectories, pose graph with RSSI, refinements (.rrd)")
            .clicked()
        {
            studio.choose_path(Purpose::ExportRerun);
        }
        if ui
            .add_enabled(has_survey, egui::Button::new("Stream to Rerun viewer"))
            .on_hover_text("to a viewer already running on this machine (`rerun`)")
            .clicked()
            && let Some(survey) = studio.curated_survey()
        {
            studio.jobs.export_rrd(
                survey,
                studio.project.editable.params.clone(),
                studio.project.editable.anchors.clone(),
                None,
            );
        }
        if ui
            .add_enabled(has_survey, egui::Button::new("Export GeoJSON…"))
            .on_hover_text(
                "anchors, nodes, edges, access points and the current run's results: one \
                 .geojson file of each into the folder chosen",
            )
            .clicked()
        {
            studio.choose_path(Purpose::ExportGeojson);
        }
        if ui
            .add_enabled(has_survey, egui::Button::new("Export g2o…"))
            .on_hover_text("the anchored trajectory and the pose graph")
            .clicked()
        {
            studio.choose_path(Purpose::ExportG2o);
        }
        if ui
            .button("Import ROS 2 bag…")
            .on_hover_text(
                "an MCAP file, a rosbag2 folder (its metadata.yaml) or a .db3, into a survey",
            )
            .clicked()
        {
            studio.choose_path(Purpose::ImportBag);
        }
        if ui
            .button("Import g2o…")
            .on_hover_text("show a pose graph (2-D or 3-D) on the map")
            .clicked()
        {
            studio.choose_path(Purpose::ImportG2o);
        }
    });
}

pub(super) fn jobs_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let mut cancel = None;
    for job in &studio.jobs.running {
        let fraction = job.fraction();
        ui.add(
            egui::ProgressBar::new(fraction)
                .desired_width(140.0)
                .text(format!("{} {:.0}%", job.kind.label(), fraction * 100.0)),
        );
        if ui
            .small_button(format!("Cancel {}", job.kind.label()))
            .clicked()
        {
            cancel = Some(job.kind);
        }
    }
    if let Some(kind) = cancel {
        studio.jobs.cancel(kind);
    }
}

pub fn status_bar_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::bottom("status_bar").show(ui, |ui| {
        ui.horizontal(|ui| {
            match &studio.survey {
                Some(s) => {
                    let refs = s
                        .frames
                        .iter()
                        .filter(|f| f.role == timtam_core::Role::Reference)
                        .count();
                    ui.label(format!(
                        "{} — {} reference, {} query frames, {} anchors",
                        s.manifest.name,
                        refs,
                        s.frames.len() - refs,
                        studio.project.editable.anchors.len()
                    ));
                }
                None => {
                    ui.label("No survey open");
                }
            }
            ui.separator();
            match studio.map_runs.placing_start {
                Some(i) if studio.tool == Tool::InitialPose => {
                    let frame = studio.run_start_frame(i).map(|(f, _)| f).unwrap_or_default();
                    ui.label(
                        RichText::new(format!(
                            "Placing the start of run {}: press where its frame {frame} is and drag towards its heading.",
                            i + 2
                        ))
                        .color(style::INITIAL_POSE),
                    );
                }
                _ => {
                    ui.label(studio.tool.hint());
                }
            }
            if studio.problem_count() > 0
                && ui
                    .button(
                        RichText::new(format!("{} problems", studio.problem_count()))
                            .color(style::ATTENTION),
                    )
                    .clicked()
            {
                studio.show_problems = true;
            }
            if let Some(last) = studio.notifications.last() {
                ui.separator();
                let colour = if last.error {
                    style::ERROR
                } else {
                    style::WEAK_TEXT
                };
                // Cut to the bar's width with an ellipsis; the whole text on hover.
                let message = egui::Label::new(RichText::new(&last.text).color(colour))
                    .truncate()
                    .sense(egui::Sense::click());
                if ui
                    .add(message)
                    .on_hover_text(format!("{}\n\n(click: all messages)", last.text))
                    .clicked()
                {
                    studio.show_messages = true;
                }
            }
        });
    });
}
