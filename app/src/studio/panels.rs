//! The studio's panels and windows around the canvas: menus and tools, the layers,
//! parameters, runs and Wi-Fi tabs, the timeline, the inspector, problems, messages and
//! toasts. Each reads the studio's state and turns clicks into plain changes of it.

use super::canvas::Tool;
use super::display::Layer;
use super::jobs::JobKind;
use super::project::{EditKind, Verdict, VerdictKind};
use super::{ParamsEditor, Selection, SortKey, Studio, Tab};
use egui::{Color32, RichText, TextureHandle, TextureOptions};
use egui_extras::{Column, TableBuilder};
use std::path::Path;
use timtam_core::params::Params;

/// Textures of the inspector's pictures (query, mosaic patch, score surface).
#[derive(Default)]
pub struct InspectorTextures {
    query: Option<TextureHandle>,
    mosaic: Option<TextureHandle>,
    surface: Option<TextureHandle>,
}

impl InspectorTextures {
    pub fn clear(&mut self) {
        *self = Self::default();
    }
}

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
            });
            ui.separator();
            for tool in Tool::ALL {
                if ui
                    .selectable_label(studio.tool == tool, tool.label())
                    .on_hover_text(tool.hint())
                    .clicked()
                {
                    studio.tool = tool;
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

fn file_menu_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.menu_button("File", |ui| {
        if ui.button("Open survey…").clicked()
            && let Some(dir) = rfd::FileDialog::new()
                .set_title("Open a survey folder")
                .pick_folder()
        {
            studio.open_survey(&dir);
        }
        if ui.button("Open project…").clicked()
            && let Some(file) = rfd::FileDialog::new()
                .add_filter("timtam project", &["json"])
                .pick_file()
        {
            studio.open_project(&file);
        }
        ui.menu_button("Recent", |ui| {
            if studio.recent.paths.is_empty() {
                ui.label("(none yet)");
            }
            for path in studio.recent.paths.clone() {
                if ui.button(path.display().to_string()).clicked() {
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
        if ui.button("Save project as…").clicked()
            && let Some(file) = rfd::FileDialog::new()
                .add_filter("timtam project", &["json"])
                .set_file_name("project.timtam.json")
                .save_file()
        {
            studio.save_project(Some(file));
        }
        ui.separator();
        if ui
            .add_enabled(
                studio.survey.is_some(),
                egui::Button::new("Export map layers…"),
            )
            .on_hover_text("mosaic, validity and weight PNGs with world files, map.json")
            .clicked()
            && let Some(dir) = rfd::FileDialog::new()
                .set_title("Export the map folder")
                .pick_folder()
            && let Some(survey) = studio.survey.clone()
        {
            studio.jobs.export(
                survey,
                studio.project.editable.params.clone(),
                studio.project.editable.anchors.clone(),
                dir,
            );
        }
        let has_survey = studio.survey.is_some();
        if ui
            .add_enabled(has_survey, egui::Button::new("Export to Rerun…"))
            .on_hover_text("mosaic layers, trajectories, pose graph with RSSI, refinements (.rrd)")
            .clicked()
            && let Some(file) = rfd::FileDialog::new()
                .add_filter("Rerun recording", &["rrd"])
                .set_file_name("survey.rrd")
                .save_file()
            && let Some(survey) = studio.survey.clone()
        {
            studio.jobs.export_rrd(
                survey,
                studio.project.editable.params.clone(),
                studio.project.editable.anchors.clone(),
                Some(file),
            );
        }
        if ui
            .add_enabled(has_survey, egui::Button::new("Stream to Rerun viewer"))
            .on_hover_text("to a viewer already running on this machine (`rerun`)")
            .clicked()
            && let Some(survey) = studio.survey.clone()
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
            .on_hover_text("anchors, nodes, edges, access points, the current run's results")
            .clicked()
            && let Some(file) = rfd::FileDialog::new()
                .add_filter("GeoJSON", &["geojson", "json"])
                .set_file_name("survey.geojson")
                .save_file()
        {
            studio.export_geojson(&file);
        }
        if ui
            .add_enabled(has_survey, egui::Button::new("Export g2o…"))
            .on_hover_text("the anchored trajectory and the pose graph")
            .clicked()
            && let Some(dir) = rfd::FileDialog::new().pick_folder()
        {
            studio.export_g2o(&dir);
        }
        if ui
            .button("Import g2o…")
            .on_hover_text("show a pose graph (2-D or 3-D) on the map")
            .clicked()
            && let Some(file) = rfd::FileDialog::new()
                .add_filter("g2o", &["g2o", "txt"])
                .pick_file()
        {
            studio.import_g2o(&file);
        }
    });
}

fn jobs_ui(studio: &mut Studio, ui: &mut egui::Ui) {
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
            ui.label(studio.tool.hint());
            if !studio.survey_problems.is_empty()
                && ui
                    .button(
                        RichText::new(format!("{} problems", studio.survey_problems.len()))
                            .color(Color32::YELLOW),
                    )
                    .clicked()
            {
                studio.show_problems = true;
            }
            if let Some(last) = studio.notifications.last() {
                ui.separator();
                let colour = if last.error {
                    Color32::LIGHT_RED
                } else {
                    Color32::GRAY
                };
                if ui.link(RichText::new(&last.text).color(colour)).clicked() {
                    studio.show_messages = true;
                }
            }
        });
    });
}

pub fn side_panel_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::right("side_panel")
        .resizable(true)
        .default_size(380.0)
        .show(ui, |ui| {
            ui.horizontal(|ui| {
                for tab in Tab::ALL {
                    if ui
                        .selectable_label(studio.tab == tab, tab.label())
                        .clicked()
                    {
                        studio.tab = tab;
                    }
                }
            });
            ui.separator();
            egui::ScrollArea::vertical()
                .auto_shrink([false, false])
                .show(ui, |ui| match studio.tab {
                    Tab::Layers => layers_tab_ui(studio, ui),
                    Tab::Parameters => params_tab_ui(studio, ui),
                    Tab::Runs => runs_tab_ui(studio, ui),
                    Tab::WiFi => wifi_tab_ui(studio, ui),
                });
        });
}

fn layers_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let names: Vec<String> = studio.map.levels.iter().map(|l| l.name()).collect();
    if !names.is_empty() {
        let current = names.get(studio.level).cloned().unwrap_or_default();
        egui::ComboBox::from_label("Level")
            .selected_text(current)
            .show_ui(ui, |ui| {
                for (i, n) in names.iter().enumerate() {
                    if ui.selectable_value(&mut studio.level, i, n).clicked() {
                        studio.fit_pending = true;
                    }
                }
            });
    }
    ui.heading("Layers");
    for layer in Layer::ALL {
        ui.horizontal(|ui| {
            let style = studio.layers.style_mut(layer);
            ui.checkbox(&mut style.visible, layer.label());
            ui.add(egui::Slider::new(&mut style.opacity, 0.0..=1.0).text("opacity"));
        });
    }
    ui.horizontal(|ui| {
        ui.label("Weight range");
        let (lo, hi) = &mut studio.layers.weight_range;
        let from = ui.label("from");
        ui.add(egui::DragValue::new(lo).range(0.0..=*hi).speed(0.2))
            .labelled_by(from.id);
        let to = ui.label("to");
        ui.add(egui::DragValue::new(hi).range(*lo..=65535.0).speed(0.2))
            .labelled_by(to.id);
    });
    ui.separator();
    ui.heading("Overlays");
    let o = &mut studio.overlays;
    ui.checkbox(&mut o.anchored, "Trajectory (anchored)");
    ui.checkbox(&mut o.odometry, "Trajectory (odometry)");
    ui.checkbox(&mut o.footprints, "Frame footprints");
    ui.checkbox(&mut o.graph, "Pose graph (RSSI probability)");
    ui.checkbox(&mut o.access_points, "Access points");
    ui.checkbox(&mut o.anchors, "Anchors");
    ui.checkbox(&mut o.initial_poses, "Initial poses");
    ui.checkbox(&mut o.results, "Refinement results");
    if studio.imported_graph.is_some() {
        ui.checkbox(&mut o.imported, "Imported g2o graph");
    }
    ui.separator();
    anchors_ui(studio, ui);
    ui.separator();
    initial_poses_ui(studio, ui);
    ui.separator();
    selection_ui(studio, ui);
}

fn anchors_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Anchors");
    if let Some(survey) = studio.survey.clone() {
        let frames: Vec<(usize, String)> = studio
            .placed_frames()
            .into_iter()
            .filter_map(|(i, _)| Some((i, survey.frames.get(i)?.frame_id.clone())))
            .collect();
        let label = studio
            .anchor_frame
            .and_then(|i| survey.frames.get(i))
            .map(|f| f.frame_id.clone())
            .unwrap_or_else(|| "nearest to the click".into());
        egui::ComboBox::from_label("Anchor frame")
            .selected_text(label)
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut studio.anchor_frame, None, "nearest to the click");
                for (i, id) in &frames {
                    ui.selectable_value(&mut studio.anchor_frame, Some(*i), id);
                }
            });
    }
    let mut delete = None;
    let mut free = None;
    egui::Grid::new("anchors").striped(true).show(ui, |ui| {
        for (i, a) in studio.project.editable.anchors.iter().enumerate() {
            let selected = studio.selection == Some(Selection::Anchor(i));
            if ui.selectable_label(selected, &a.frame_id).clicked() {
                studio.selection = Some(Selection::Anchor(i));
            }
            ui.label(format!("{:.2}, {:.2}", a.pose.x, a.pose.y));
            match a.pose.theta {
                Some(t) => {
                    if ui
                        .small_button(format!("{:.1}°", t.to_degrees()))
                        .on_hover_text("free the heading")
                        .clicked()
                    {
                        free = Some(i);
                    }
                }
                None => {
                    ui.label("heading free");
                }
            }
            if ui.small_button("Delete").clicked() {
                delete = Some(i);
            }
            ui.end_row();
        }
    });
    if let Some(i) = delete {
        studio.delete_anchor(i);
    }
    if let Some(i) = free {
        studio.edit(EditKind::Anchors, "Free anchor heading", |e| {
            if let Some(a) = e.anchors.get_mut(i) {
                a.pose.theta = None;
            }
        });
    }
}

fn initial_poses_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Initial poses");
    let Some(survey) = studio.survey.clone() else {
        return;
    };
    let queries: Vec<(usize, String)> = survey
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.role == timtam_core::Role::Query)
        .map(|(i, f)| (i, f.frame_id.clone()))
        .collect();
    let label = studio
        .initial_pose_frame
        .and_then(|i| survey.frames.get(i))
        .map(|f| f.frame_id.clone())
        .unwrap_or_else(|| "(none)".into());
    egui::ComboBox::from_label("Query frame")
        .selected_text(label)
        .show_ui(ui, |ui| {
            for (i, id) in &queries {
                ui.selectable_value(&mut studio.initial_pose_frame, Some(*i), id);
            }
        });
    let mut remove = None;
    for (id, p) in &studio.project.editable.initial_poses {
        ui.horizontal(|ui| {
            ui.label(format!(
                "{id}: {:.2}, {:.2}, {:.1}°",
                p[0],
                p[1],
                p[2].to_degrees()
            ));
            if ui.small_button("Remove").clicked() {
                remove = Some(id.clone());
            }
        });
    }
    if let Some(id) = remove {
        studio.edit(EditKind::InitialPoses, "Remove initial pose", |e| {
            e.initial_poses.remove(&id);
        });
    }
}

fn selection_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some(sel) = studio.selection.clone() else {
        return;
    };
    let Some(survey) = studio.survey.clone() else {
        return;
    };
    ui.heading("Selected");
    match sel {
        Selection::Frame(i) => {
            if let Some(f) = survey.frames.get(i) {
                ui.label(format!(
                    "frame {} ({}), t = {:.2} s",
                    f.frame_id,
                    f.role.as_str(),
                    f.time_s
                ));
                if let Some(p) = studio
                    .poses
                    .as_ref()
                    .and_then(|p| p.world_from_vehicle.get(i).copied().flatten())
                {
                    ui.label(format!(
                        "anchored pose {:.3}, {:.3}, {:.2}°",
                        p.x,
                        p.y,
                        p.theta.to_degrees()
                    ));
                }
                if let Some(g) = f.gt {
                    ui.label(format!(
                        "ground truth {:.3}, {:.3}, {:.2}°",
                        g.x,
                        g.y,
                        g.theta.to_degrees()
                    ));
                }
                ui.label(format!("image {}", f.image));
                if ui.button("Anchor this frame here").clicked()
                    && let Some(p) = studio
                        .poses
                        .as_ref()
                        .and_then(|p| p.world_from_vehicle.get(i).copied().flatten())
                {
                    let frame_id = f.frame_id.clone();
                    studio.edit(EditKind::Anchors, &format!("Anchor {frame_id}"), |e| {
                        e.anchors.retain(|a| a.frame_id != frame_id);
                        e.anchors.push(timtam_core::survey::Anchor {
                            frame_id: frame_id.clone(),
                            pose: timtam_core::survey::AnchorPose {
                                x: p.x,
                                y: p.y,
                                theta: Some(p.theta),
                            },
                        });
                    });
                }
            }
        }
        Selection::Node(i) => {
            if let Some(n) = survey.graph.as_ref().and_then(|g| g.nodes.get(i)) {
                ui.label(format!(
                    "node {} ({}) at {:.2}, {:.2}, {:.2}",
                    n.node_id,
                    n.gallery.as_deref().unwrap_or("no gallery"),
                    n.position[0],
                    n.position[1],
                    n.position[2]
                ));
                if let Some(s) = studio.rssi.as_ref().and_then(|r| r.scans.get(studio.scan)) {
                    match (
                        s.likelihood.log_likelihood.get(i).copied().flatten(),
                        s.likelihood.probability.get(i).copied().flatten(),
                    ) {
                        (Some(ll), Some(p)) => ui.label(format!(
                            "this scan: log-likelihood {ll:.3}, probability {p:.4}"
                        )),
                        _ => ui.label("this scan: excluded"),
                    };
                }
            }
        }
        Selection::AccessPoint(i) => {
            if let Some(ap) = survey.access_points.get(i) {
                ui.label(format!(
                    "access point {} in {} at {:.2}, {:.2}, {:.2}, wall normal {:.2}, {:.2}",
                    ap.bssid,
                    ap.gallery,
                    ap.position[0],
                    ap.position[1],
                    ap.position[2],
                    ap.normal[0],
                    ap.normal[1]
                ));
            }
        }
        Selection::Anchor(i) => {
            if let Some(a) = studio.project.editable.anchors.get(i).cloned() {
                ui.label(format!(
                    "anchor of {} at {:.3}, {:.3}",
                    a.frame_id, a.pose.x, a.pose.y
                ));
                if ui.button("Delete anchor").clicked() {
                    studio.delete_anchor(i);
                }
            }
        }
        Selection::Result { run, index } => {
            if let Some(r) = studio
                .project
                .runs
                .get(run)
                .and_then(|r| r.results.get(index))
            {
                ui.label(format!(
                    "{}: confidence {:.3}, applied {}",
                    r.frame_id, r.confidence, r.applied
                ));
            }
        }
    }
}

/// The parameters as editable text fields, by key path.
pub fn params_fields(params: &Params) -> ParamsEditor {
    let mut fields = Vec::new();
    if let Ok(serde_json::Value::Object(sections)) = serde_json::to_value(params) {
        for (section, values) in sections {
            if let serde_json::Value::Object(values) = values {
                for (key, value) in values {
                    if value.is_object() {
                        continue;
                    }
                    let text = match &value {
                        serde_json::Value::String(s) => s.clone(),
                        other => other.to_string(),
                    };
                    fields.push((format!("{section}.{key}"), text));
                }
            }
        }
    }
    ParamsEditor {
        fields,
        error: None,
    }
}

/// The parameters the fields describe, or the error naming the field.
pub fn params_from_fields(base: &Params, fields: &[(String, String)]) -> Result<Params, String> {
    let mut doc = serde_json::to_value(base).map_err(|e| e.to_string())?;
    for (path, text) in fields {
        let Some((section, key)) = path.split_once('.') else {
            continue;
        };
        let value: serde_json::Value = match serde_json::from_str(text.trim()) {
            Ok(v @ serde_json::Value::Number(_)) => v,
            _ if key == "score" || key == "confidence" => {
                serde_json::Value::String(text.trim().to_string())
            }
            _ => return Err(format!("`{path}`: `{text}` is not a number")),
        };
        doc[section][key] = value;
    }
    Params::parse(Path::new("parameters"), &doc.to_string()).map_err(|e| {
        let text = e.to_string();
        text.strip_prefix("parameters: ")
            .unwrap_or(&text)
            .to_string()
    })
}

fn params_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Parameters");
    ui.label("Every tunable of PARAMS.json; checked as you type.");
    let mut changed = false;
    egui::Grid::new("params")
        .striped(true)
        .num_columns(2)
        .show(ui, |ui| {
            for (key, text) in studio.params_editor.fields.iter_mut() {
                let label = ui.label(key.as_str());
                let edit = egui::TextEdit::singleline(text).desired_width(120.0);
                if ui.add(edit).labelled_by(label.id).changed() {
                    changed = true;
                }
                ui.end_row();
            }
        });
    let parsed = params_from_fields(
        &studio.project.editable.params,
        &studio.params_editor.fields,
    );
    if changed || studio.params_editor.error.is_some() {
        studio.params_editor.error = parsed.as_ref().err().cloned();
    }
    if let Some(e) = &studio.params_editor.error {
        ui.colored_label(Color32::LIGHT_RED, e.to_string());
    }
    ui.horizontal(|ui| {
        let ok = parsed
            .as_ref()
            .ok()
            .filter(|p| **p != studio.project.editable.params)
            .cloned();
        if ui
            .add_enabled(ok.is_some(), egui::Button::new("Apply"))
            .clicked()
            && let Some(p) = ok
        {
            studio.edit(EditKind::Params, "Change parameters", |e| e.params = p);
        }
        if ui.button("Reset fields").clicked() {
            studio.reset_params_editor();
        }
        if ui.button("Defaults").clicked() {
            studio.params_editor = params_fields(&Params::default());
            studio.params_editor.error = None;
        }
    });
}

fn run_error(r: &timtam_core::pipeline::QueryResult) -> Option<f64> {
    r.gt.map(|g| (r.final_pose[0] - g[0]).hypot(r.final_pose[1] - g[1]))
}

fn runs_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        let ready = studio.refine_map.is_some() && !studio.jobs.is_running(JobKind::Refine);
        if ui
            .add_enabled(ready, egui::Button::new("Refine queries"))
            .clicked()
        {
            studio.start_refine();
        }
        if !studio.project.runs.is_empty() {
            let current = studio.current_run.unwrap_or(0);
            let name = studio
                .project
                .runs
                .get(current)
                .map(|r| r.name.clone())
                .unwrap_or_default();
            egui::ComboBox::from_label("Run")
                .selected_text(name)
                .show_ui(ui, |ui| {
                    for (i, r) in studio.project.runs.iter().enumerate() {
                        ui.selectable_value(&mut studio.current_run, Some(i), &r.name);
                    }
                });
        }
    });
    let Some(run_index) = studio
        .current_run
        .filter(|i| *i < studio.project.runs.len())
    else {
        ui.label("No run yet: build the mosaic, then Refine queries.");
        return;
    };
    let run = &studio.project.runs[run_index];
    let applied = run.results.iter().filter(|r| r.applied).count();
    ui.label(format!(
        "{} queries, {applied} applied, {} skipped, threshold {:.2}",
        run.results.len(),
        run.skipped.len(),
        run.params.refine.threshold
    ));
    ui.horizontal(|ui| {
        ui.label("Show");
        let f = &mut studio.filter;
        ui.selectable_value(&mut f.applied, None, "all");
        ui.selectable_value(&mut f.applied, Some(true), "applied");
        ui.selectable_value(&mut f.applied, Some(false), "not applied");
        ui.checkbox(&mut f.only_unreviewed, "unreviewed");
    });
    ui.add(egui::Slider::new(&mut studio.filter.min_confidence, 0.0..=1.0).text("min confidence"));
    let verdicts = studio
        .project
        .editable
        .verdicts
        .get(&run_index)
        .cloned()
        .unwrap_or_default();
    let mut rows: Vec<usize> = (0..run.results.len())
        .filter(|&i| {
            let r = &run.results[i];
            studio.filter.applied.is_none_or(|a| r.applied == a)
                && r.confidence >= studio.filter.min_confidence
                && (!studio.filter.only_unreviewed || !verdicts.contains_key(&r.frame_id))
        })
        .collect();
    let key = |i: &usize| -> (f64, String) {
        let r = &run.results[*i];
        match studio.filter.sort {
            SortKey::Frame => (0.0, r.frame_id.clone()),
            SortKey::Confidence => (r.confidence, String::new()),
            SortKey::Error => (run_error(r).unwrap_or(f64::INFINITY), String::new()),
            SortKey::Verdict => (
                verdicts
                    .get(&r.frame_id)
                    .map(|v| v.kind as usize as f64)
                    .unwrap_or(-1.0),
                String::new(),
            ),
        }
    };
    rows.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
    });
    if studio.filter.descending {
        rows.reverse();
    }
    let mut clicked_row = None;
    let mut sort_clicked = None;
    let selected_index = match &studio.selection {
        Some(Selection::Result { run, index }) if *run == run_index => Some(*index),
        _ => None,
    };
    TableBuilder::new(ui)
        .id_salt("results")
        .striped(true)
        .column(Column::auto().at_least(70.0))
        .column(Column::auto())
        .column(Column::auto())
        .column(Column::auto())
        .column(Column::remainder())
        .max_scroll_height(260.0)
        .header(20.0, |mut header| {
            for (label, key) in [
                ("Frame", Some(SortKey::Frame)),
                ("Applied", None),
                ("Confidence", Some(SortKey::Confidence)),
                ("Error m", Some(SortKey::Error)),
                ("Verdict", Some(SortKey::Verdict)),
            ] {
                header.col(|ui| match key {
                    Some(k) => {
                        let arrow = if studio.filter.sort == k {
                            if studio.filter.descending {
                                " (desc)"
                            } else {
                                " (asc)"
                            }
                        } else {
                            ""
                        };
                        if ui.button(format!("{label}{arrow}")).clicked() {
                            sort_clicked = Some(k);
                        }
                    }
                    None => {
                        ui.strong(label);
                    }
                });
            }
        })
        .body(|mut body| {
            for &i in &rows {
                let r = &run.results[i];
                body.row(18.0, |mut row| {
                    row.set_selected(selected_index == Some(i));
                    row.col(|ui| {
                        if ui
                            .selectable_label(selected_index == Some(i), &r.frame_id)
                            .clicked()
                        {
                            clicked_row = Some(i);
                        }
                    });
                    row.col(|ui| {
                        ui.label(if r.applied { "yes" } else { "no" });
                    });
                    row.col(|ui| {
                        ui.label(format!("{:.3}", r.confidence));
                    });
                    row.col(|ui| {
                        ui.label(
                            run_error(r)
                                .map(|e| format!("{e:.3}"))
                                .unwrap_or("–".into()),
                        );
                    });
                    row.col(|ui| {
                        ui.label(
                            verdicts
                                .get(&r.frame_id)
                                .map(|v| v.kind.label())
                                .unwrap_or(""),
                        );
                    });
                });
            }
        });
    if let Some(k) = sort_clicked {
        if studio.filter.sort == k {
            studio.filter.descending = !studio.filter.descending;
        } else {
            studio.filter.sort = k;
            studio.filter.descending = false;
        }
    }
    if let Some(i) = clicked_row {
        studio.selection = Some(Selection::Result {
            run: run_index,
            index: i,
        });
        studio.start_inspect(run_index, i);
    }
    ui.separator();
    run_plots_ui(studio, ui, run_index);
}

fn run_plots_ui(studio: &Studio, ui: &mut egui::Ui, run_index: usize) {
    use egui_plot::{Legend, Line, Plot, PlotPoints, Points, VLine};
    let Some(run) = studio.project.runs.get(run_index) else {
        return;
    };
    let err = |p: [f64; 3], g: [f64; 3]| (p[0] - g[0]).hypot(p[1] - g[1]);
    let mut coarse: Vec<f64> = run
        .results
        .iter()
        .filter_map(|r| Some(err(r.coarse, r.gt?)))
        .collect();
    let mut fin: Vec<f64> = run
        .results
        .iter()
        .filter_map(|r| Some(err(r.final_pose, r.gt?)))
        .collect();
    if coarse.is_empty() {
        ui.label("No ground truth in this survey: no error plots.");
        return;
    }
    coarse.sort_by(f64::total_cmp);
    fin.sort_by(f64::total_cmp);
    let cdf = |v: &[f64]| -> PlotPoints<'static> {
        let n = v.len() as f64;
        v.iter()
            .enumerate()
            .map(|(i, e)| [*e, (i + 1) as f64 / n])
            .collect()
    };
    ui.label("Error CDF (m)");
    Plot::new("error_cdf")
        .height(150.0)
        .legend(Legend::default())
        .x_axis_label("error m")
        .y_axis_label("fraction")
        .show(ui, |p| {
            p.line(
                Line::new("coarse", cdf(&coarse))
                    .color(Color32::from_rgb(255, 150, 60))
                    .allow_band(false),
            );
            p.line(
                Line::new("final", cdf(&fin))
                    .color(Color32::from_rgb(90, 220, 110))
                    .allow_band(false),
            );
        });
    ui.label("Confidence against refined error");
    let pts: PlotPoints = run
        .results
        .iter()
        .filter_map(|r| {
            let g = r.gt?;
            Some([
                (r.refined[0] - g[0]).hypot(r.refined[1] - g[1]),
                r.confidence,
            ])
        })
        .collect();
    let threshold = run.params.refine.threshold;
    Plot::new("confidence")
        .height(150.0)
        .x_axis_label("refined error m")
        .y_axis_label("confidence")
        .show(ui, |p| {
            p.points(
                Points::new("queries", pts)
                    .radius(3.0)
                    .color(Color32::from_rgb(120, 200, 255)),
            );
            p.hline(egui_plot::HLine::new("threshold", threshold).color(Color32::LIGHT_RED));
            p.vline(VLine::new("10 cm", 0.10).color(Color32::GRAY));
        });
}

fn wifi_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some(survey) = studio.survey.clone() else {
        ui.label("No survey open.");
        return;
    };
    let Some(report) = &studio.rssi else {
        if survey.graph.is_none() {
            ui.label(
                "This survey has no pose graph (nodes.csv or graph.g2o): no Wi-Fi localisation.",
            );
        } else {
            ui.label("Computing likelihoods…");
        }
        return;
    };
    let s = &report.summary;
    ui.label(format!(
        "{} scans: availability {:.1}%, top-1 {:.1}%, top-3 {:.1}%, median error {}",
        s.scans,
        100.0 * s.availability,
        100.0 * s.top1,
        100.0 * s.top3,
        s.median_error_m
            .map(|e| format!("{e:.2} m"))
            .unwrap_or("n/a".into())
    ));
    if report.scans.is_empty() {
        return;
    }
    let last = report.scans.len() - 1;
    let mut scan = studio.scan.min(last);
    let time = report.scans[scan].likelihood.time_s;
    ui.add(egui::Slider::new(&mut scan, 0..=last).text(format!("scan (t = {time:.1} s)")));
    if scan != studio.scan {
        studio.scan = scan;
        studio.overlays.graph = true;
    }
    let Some(r) = report.scans.get(studio.scan) else {
        return;
    };
    let l = &r.likelihood;
    let graph = survey.graph.as_ref();
    let node_name = |i: Option<usize>| {
        i.and_then(|i| graph?.nodes.get(i))
            .map(|n| n.node_id.clone())
            .unwrap_or_else(|| "–".into())
    };
    match &l.failure {
        Some(f) => {
            ui.colored_label(Color32::LIGHT_RED, format!("localisation failed: {f}"));
        }
        None => {
            ui.label(format!(
                "best node {} ({} candidates of {}), truth nearest {}{}",
                node_name(l.best_node),
                l.candidates,
                l.log_likelihood.len(),
                node_name(r.gt_node),
                r.error_m
                    .map(|e| format!(", error {e:.2} m"))
                    .unwrap_or_default()
            ));
        }
    }
    ui.label("Heard access points (observed against modelled at the best node):");
    let scene_model = timtam_core::wifi::WifiModel::new(
        &studio.project.editable.params.wifi,
        &survey.access_points,
    );
    egui::Grid::new("heard").striped(true).show(ui, |ui| {
        ui.strong("BSSID");
        ui.strong("observed");
        ui.strong("modelled");
        ui.end_row();
        if let Some(scan) = survey.scans.get(studio.scan) {
            for reading in &scan.readings {
                let ap = survey
                    .access_points
                    .iter()
                    .find(|a| a.bssid == reading.bssid);
                let modelled = match (ap, l.best_node.and_then(|b| graph?.nodes.get(b))) {
                    (Some(ap), Some(node)) => {
                        let d = timtam_core::wifi::dist3(node.position, ap.position);
                        format!("{:.1} dBm", scene_model.for_ap(&ap.bssid).rssi_at(d))
                    }
                    (Some(_), None) => "–".into(),
                    (None, _) => "unknown AP".into(),
                };
                let strongest = l.strongest_ap.as_deref() == Some(reading.bssid.as_str());
                ui.label(if strongest {
                    format!("{} (strongest)", reading.bssid)
                } else {
                    reading.bssid.clone()
                });
                ui.label(format!("{:.1} dBm", reading.rssi_dbm));
                ui.label(modelled);
                ui.end_row();
            }
        }
    });
    if !s.unknown_bssids.is_empty() {
        ui.label("Unknown access points in this survey (readings):");
        for (b, n) in &s.unknown_bssids {
            ui.label(format!("  {b}: {n}"));
        }
    }
    let failures: Vec<f64> = report
        .scans
        .iter()
        .filter(|s| !s.likelihood.available())
        .map(|s| s.likelihood.time_s)
        .collect();
    if !failures.is_empty() {
        ui.colored_label(
            Color32::YELLOW,
            format!(
                "{} scans failed (t = {:.0}–{:.0} s among them)",
                failures.len(),
                failures.first().copied().unwrap_or(0.0),
                failures.last().copied().unwrap_or(0.0)
            ),
        );
    }
}

pub fn timeline_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::bottom("timeline").show(ui, |ui| {
        ui.horizontal(|ui| {
            let total = studio.map.frames_total.max(
                studio
                    .building
                    .as_ref()
                    .map(|b| b.frames_total)
                    .unwrap_or(0),
            );
            let shown = studio
                .building
                .as_ref()
                .map(|b| b.frames_done)
                .unwrap_or(studio.map.frames_done);
            let play = if studio.timeline.playing {
                "Pause"
            } else {
                "Play"
            };
            if ui.add_enabled(total > 0, egui::Button::new(play)).clicked() {
                studio.timeline.playing = !studio.timeline.playing;
                if studio.timeline.playing && studio.timeline.target.is_none() {
                    studio.timeline.target = Some(0);
                }
            }
            let mut n = studio.timeline.target.unwrap_or(shown);
            let slider = egui::Slider::new(&mut n, 0..=total.max(1)).text("frames in the mosaic");
            let response = ui.add_enabled(total > 0, slider);
            if response.drag_stopped() || (response.changed() && !response.dragged()) {
                studio.timeline.playing = false;
                studio.timeline.target = (n < total).then_some(n);
                studio.start_build(Some(n));
            }
            ui.label(format!("showing the mosaic after frame {shown} of {total}"));
        });
    });
}

pub fn problems_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let mut open = studio.show_problems;
    egui::Window::new("Survey problems")
        .open(&mut open)
        .default_width(520.0)
        .show(ctx, |ui| {
            if studio.survey_problems.is_empty() {
                ui.label("None.");
            }
            egui::ScrollArea::vertical()
                .max_height(300.0)
                .show(ui, |ui| {
                    for p in &studio.survey_problems {
                        ui.label(RichText::new(p).monospace());
                    }
                });
        });
    studio.show_problems = open;
}

pub fn messages_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let mut open = studio.show_messages;
    egui::Window::new("Messages")
        .open(&mut open)
        .default_width(520.0)
        .show(ctx, |ui| {
            egui::ScrollArea::vertical()
                .max_height(300.0)
                .show(ui, |ui| {
                    for n in studio.notifications.iter().rev() {
                        let colour = if n.error {
                            Color32::LIGHT_RED
                        } else {
                            Color32::GRAY
                        };
                        ui.colored_label(colour, &n.text);
                    }
                });
        });
    studio.show_messages = open;
}

pub fn toasts_ui(studio: &mut Studio, ctx: &egui::Context) {
    let recent: Vec<(bool, String)> = studio
        .notifications
        .iter()
        .rev()
        .filter(|n| n.at.elapsed().as_secs_f32() < 6.0)
        .take(3)
        .map(|n| (n.error, n.text.clone()))
        .collect();
    if recent.is_empty() {
        return;
    }
    egui::Area::new(egui::Id::unique("toasts"))
        .anchor(egui::Align2::RIGHT_BOTTOM, egui::vec2(-400.0, -90.0))
        .show(ctx, |ui| {
            for (error, text) in recent {
                egui::Frame::popup(ui.style()).show(ui, |ui| {
                    ui.set_max_width(360.0);
                    let colour = if error {
                        Color32::LIGHT_RED
                    } else {
                        ui.visuals().text_color()
                    };
                    ui.colored_label(colour, text);
                });
            }
        });
    ctx.request_repaint_after(std::time::Duration::from_millis(500));
}

fn gray_texture(ctx: &egui::Context, name: &str, w: usize, h: usize, px: &[u8]) -> TextureHandle {
    let pixels: Vec<Color32> = px.iter().map(|&g| Color32::from_gray(g)).collect();
    ctx.load_texture(
        name,
        egui::ColorImage::new([w, h], pixels),
        TextureOptions::LINEAR,
    )
}

pub fn inspector_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let Some(Selection::Result { run, index }) = studio.selection.clone() else {
        return;
    };
    let Some(result) = studio
        .project
        .runs
        .get(run)
        .and_then(|r| r.results.get(index))
        .cloned()
    else {
        return;
    };
    let threshold = studio.project.runs[run].params.refine.threshold;
    let mut open = true;
    egui::Window::new(format!("Inspector — {}", result.frame_id))
        .id(egui::Id::unique("inspector"))
        .open(&mut open)
        .default_width(560.0)
        .default_pos(egui::pos2(60.0, 80.0))
        .show(ctx, |ui| {
            let current = studio
                .inspection
                .as_ref()
                .filter(|i| i.run == run && i.frame_id == result.frame_id);
            match current {
                None => {
                    ui.horizontal(|ui| {
                        ui.spinner();
                        ui.label("refining this query again for its score surface…");
                    });
                }
                Some(inspection) => {
                    if let Some(p) = &inspection.patches {
                        let (w, h) = (p.width as usize, p.height as usize);
                        let t = &mut studio.textures;
                        let q = t
                            .query
                            .get_or_insert_with(|| {
                                gray_texture(ctx, "inspector query", w, h, &p.query)
                            })
                            .clone();
                        let m = t
                            .mosaic
                            .get_or_insert_with(|| {
                                gray_texture(ctx, "inspector mosaic", w, h, &p.mosaic)
                            })
                            .clone();
                        let size = egui::vec2(260.0, 260.0 * h as f32 / w.max(1) as f32);
                        ui.horizontal(|ui| {
                            ui.vertical(|ui| {
                                ui.label("query at its best fit");
                                ui.image((q.id(), size));
                            });
                            ui.vertical(|ui| {
                                ui.label("mosaic under it");
                                ui.image((m.id(), size));
                            });
                        });
                    }
                    surface_ui(ui, ctx, &mut studio.textures, &inspection.refinement);
                }
            }
            ui.horizontal(|ui| {
                ui.label(format!(
                    "confidence {:.3} against threshold {threshold:.2}",
                    result.confidence
                ));
            });
            let (bar, _) = ui.allocate_exact_size(egui::vec2(300.0, 14.0), egui::Sense::hover());
            let painter = ui.painter_at(bar);
            painter.rect_filled(bar, 2.0, Color32::from_gray(50));
            let fill = egui::Rect::from_min_size(
                bar.min,
                egui::vec2(
                    bar.width() * result.confidence.clamp(0.0, 1.0) as f32,
                    bar.height(),
                ),
            );
            let colour = if result.applied {
                Color32::from_rgb(90, 220, 110)
            } else {
                Color32::from_rgb(235, 70, 70)
            };
            painter.rect_filled(fill, 2.0, colour);
            let tx = bar.left() + bar.width() * threshold.clamp(0.0, 1.0) as f32;
            painter.line_segment(
                [
                    egui::pos2(tx, bar.top() - 2.0),
                    egui::pos2(tx, bar.bottom() + 2.0),
                ],
                egui::Stroke::new(2.0, Color32::WHITE),
            );
            egui::Grid::new("inspector_numbers")
                .striped(true)
                .show(ui, |ui| {
                    let row = |ui: &mut egui::Ui, name: &str, p: Option<[f64; 3]>| {
                        ui.label(name);
                        match p {
                            Some(p) => {
                                ui.label(format!("{:.3}", p[0]));
                                ui.label(format!("{:.3}", p[1]));
                                ui.label(format!("{:.2}°", p[2].to_degrees()));
                                match result.gt {
                                    Some(g) => ui.label(format!(
                                        "{:.3} m",
                                        (p[0] - g[0]).hypot(p[1] - g[1])
                                    )),
                                    None => ui.label(""),
                                };
                            }
                            None => {
                                ui.label("–");
                            }
                        }
                        ui.end_row();
                    };
                    ui.strong("");
                    ui.strong("x");
                    ui.strong("y");
                    ui.strong("heading");
                    ui.strong("error");
                    ui.end_row();
                    row(ui, "coarse", Some(result.coarse));
                    row(ui, "refined", Some(result.refined));
                    row(ui, "ground truth", result.gt);
                });
            ui.label(match (&result.applied, &result.reason) {
                (true, _) => "applied".to_string(),
                (false, Some(r)) => format!("not applied: {r}"),
                (false, None) => "not applied".to_string(),
            });
            ui.separator();
            verdict_ui(studio, ui, run, &result.frame_id);
        });
    if !open {
        studio.selection = None;
    }
}

fn surface_ui(
    ui: &mut egui::Ui,
    ctx: &egui::Context,
    textures: &mut InspectorTextures,
    r: &timtam_core::refine::Refinement,
) {
    let s = &r.surface;
    let Some((slice, bx, by)) = s.best else {
        ui.label("no candidate overlapped the mosaic enough: no score surface");
        return;
    };
    let Some(scores) = s.slices.get(slice) else {
        return;
    };
    let (nx, ny) = (s.nx, s.ny);
    let tex = textures
        .surface
        .get_or_insert_with(|| {
            let finite: Vec<f32> = scores
                .scores
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .collect();
            let lo = finite.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let span = (hi - lo).max(1e-6);
            // Lower is better: the best fit is bright.
            let pixels: Vec<Color32> = scores
                .scores
                .iter()
                .map(|v| {
                    if v.is_finite() {
                        let [r, g, b] =
                            timtam_core::colormap::viridis(1.0 - ((v - lo) / span) as f64);
                        Color32::from_rgb(r, g, b)
                    } else {
                        Color32::from_gray(30)
                    }
                })
                .collect();
            ctx.load_texture(
                "inspector surface",
                egui::ColorImage::new([nx, ny], pixels),
                TextureOptions::NEAREST,
            )
        })
        .clone();
    ui.label(format!(
        "score surface at the best heading ({:+.2}°): {nx}×{ny} candidates every {} px; best: white circle, runner-up: red triangle",
        scores.heading_offset_rad.to_degrees(),
        s.stride
    ));
    let size = egui::vec2(300.0, 300.0 * ny as f32 / nx.max(1) as f32);
    let response = ui.image((tex.id(), size));
    let rect = response.rect;
    let cell = |ix: usize, iy: usize| {
        egui::pos2(
            rect.left() + (ix as f32 + 0.5) * rect.width() / nx as f32,
            rect.top() + (iy as f32 + 0.5) * rect.height() / ny as f32,
        )
    };
    let painter = ui.painter_at(rect);
    painter.circle_stroke(cell(bx, by), 6.0, egui::Stroke::new(2.0, Color32::WHITE));
    if let Some((_, rx, ry)) = s.runner_up {
        let c = cell(rx, ry);
        painter.add(egui::Shape::closed_line(
            vec![
                c + egui::vec2(0.0, -7.0),
                c + egui::vec2(6.0, 5.0),
                c + egui::vec2(-6.0, 5.0),
            ],
            egui::Stroke::new(2.0, Color32::from_rgb(255, 90, 90)),
        ));
    }
}

fn verdict_ui(studio: &mut Studio, ui: &mut egui::Ui, run: usize, frame_id: &str) {
    let current = studio
        .project
        .editable
        .verdicts
        .get(&run)
        .and_then(|v| v.get(frame_id))
        .cloned();
    ui.horizontal(|ui| {
        ui.label("Verdict:");
        for kind in VerdictKind::ALL {
            let selected = current.as_ref().is_some_and(|v| v.kind == kind);
            if ui.selectable_label(selected, kind.label()).clicked() {
                let note = current.as_ref().map(|v| v.note.clone()).unwrap_or_default();
                let id = frame_id.to_string();
                studio.edit(EditKind::Verdicts, &format!("Verdict on {id}"), |e| {
                    e.verdicts
                        .entry(run)
                        .or_default()
                        .insert(id, Verdict { kind, note });
                });
            }
        }
    });
    if let Some(v) = current {
        let mut note = v.note.clone();
        let response = ui.add(
            egui::TextEdit::multiline(&mut note)
                .hint_text("note")
                .desired_rows(2),
        );
        if response.changed() {
            let id = frame_id.to_string();
            // Typing is not one undo step per letter: the note is saved as typed.
            studio
                .project
                .editable
                .verdicts
                .entry(run)
                .or_default()
                .insert(id, Verdict { kind: v.kind, note });
        }
        if response.lost_focus() {
            studio.edit(EditKind::Verdicts, "Note", |_| {});
            let path = studio
                .project_path
                .clone()
                .or_else(|| studio.autosave_path.clone());
            if let Some(p) = path
                && let Err(e) = studio.project.save(&p)
            {
                studio.notify_error(format!("autosave: {e:#}"));
            }
        }
    }
}
