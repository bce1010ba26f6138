//! The Layers tab: the level, each layer with its opacity and colour range, the
//! overlays, the mine plan, the anchors and initial poses lists, and what is selected.

use super::super::display::Layer;
use super::super::project::EditKind;
use super::super::{Selection, Studio};
use egui::RichText;

pub(super) fn layers_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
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
    let has_relief = studio
        .map
        .levels
        .get(studio.level)
        .is_some_and(|l| l.relief.is_some());
    if has_relief {
        ui.horizontal(|ui| {
            let style = &mut studio.layers.relief;
            ui.checkbox(&mut style.visible, "Relief of the back");
            ui.add(egui::Slider::new(&mut style.opacity, 0.0..=1.0).text("opacity"));
        });
        ui.horizontal(|ui| {
            let range = ui.label("Relief range ± mm");
            ui.add(
                egui::DragValue::new(&mut studio.layers.relief_range_mm)
                    .range(1.0..=1000.0)
                    .speed(0.5),
            )
            .labelled_by(range.id);
        });
    }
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
    ui.checkbox(&mut o.edges, "Registration edges (by residual)");
    if studio.survey.as_ref().is_some_and(|s| s.levels().len() > 1) {
        ui.checkbox(
            &mut studio.overlays.other_levels_greyed,
            "Other levels' items greyed (off: hidden)",
        )
        .on_hover_text("anchors, pose-graph nodes and access points of the levels not shown");
    }
    if studio
        .survey
        .as_ref()
        .is_some_and(|s| !s.markers.is_empty())
    {
        ui.checkbox(&mut studio.overlays.marks, "Survey marks (by status)");
    }
    if studio.map_runs.outcome.is_some() {
        ui.checkbox(
            &mut studio.overlays.map_runs,
            "Changes between runs, automatic anchors",
        );
    }
    ui.separator();
    super::plan::plan_ui(studio, ui);
    ui.separator();
    edges_ui(studio, ui);
    if studio
        .survey
        .as_ref()
        .is_some_and(|s| !s.markers.is_empty())
    {
        ui.separator();
        super::marks::marks_ui(studio, ui);
    }
    ui.separator();
    anchors_ui(studio, ui);
    ui.separator();
    initial_poses_ui(studio, ui);
    ui.separator();
    super::curation::curation_ui(studio, ui);
    ui.separator();
    selection_ui(studio, ui);
}

/// The pose solve's edges for review: how many there are, the ones that disagree with
/// the rest and the ones a reviewer decided on, each to reject, accept or leave to the
/// solver (with undo, like every edit); the poses re-solve and the mosaic rebuilds.
pub(super) fn edges_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    use timtam_core::anchors::EdgeReview;
    ui.heading("Pose graph");
    let Some(poses) = studio.poses.clone() else {
        ui.label("Not solved yet.");
        return;
    };
    let registrations = poses
        .edges
        .iter()
        .filter(|e| e.kind != timtam_core::anchors::EdgeKind::Odometry)
        .count();
    let listed: Vec<&timtam_core::anchors::EdgeResidual> = poses
        .edges
        .iter()
        .filter(|e| e.disagrees() || e.review.is_some())
        .collect();
    let disagreeing = listed.iter().filter(|e| e.disagrees()).count();
    ui.label(format!(
        "{} edges ({registrations} registrations), {disagreeing} disagree with the rest",
        poses.edges.len()
    ));
    if listed.is_empty() {
        return;
    }
    let mut decision = None;
    let mut centre = None;
    egui::ScrollArea::vertical()
        .id_salt("edges")
        .max_height(160.0)
        .show(ui, |ui| {
            egui::Grid::new("edges").striped(true).show(ui, |ui| {
                for e in listed.iter().take(200) {
                    let key = e.key();
                    let selected = studio.selection == Some(Selection::Edge(key.clone()));
                    let name = format!("{} {} - {}", e.kind.name(), e.from, e.to);
                    if ui
                        .selectable_label(
                            selected,
                            RichText::new(name).color(super::super::canvas::edge_colour(e)),
                        )
                        .clicked()
                    {
                        studio.selection = Some(Selection::Edge(key.clone()));
                        studio.overlays.edges = true;
                        centre = Some((e.from.clone(), e.to.clone()));
                    }
                    ui.label(format!(
                        "{:.1} mm, {:.1} sigma",
                        e.residual_mm, e.normalised
                    ));
                    match e.review {
                        None => {
                            if ui.small_button("Reject").clicked() {
                                decision =
                                    Some((key.clone(), Some(EdgeReview::Rejected), "Reject edge"));
                            }
                            if ui.small_button("Accept").clicked() {
                                decision =
                                    Some((key.clone(), Some(EdgeReview::Accepted), "Accept edge"));
                            }
                        }
                        Some(review) => {
                            ui.label(match review {
                                EdgeReview::Rejected => "rejected",
                                EdgeReview::Accepted => "accepted",
                            });
                            if ui.small_button("Clear").clicked() {
                                decision = Some((key.clone(), None, "Clear edge review"));
                            }
                        }
                    }
                    ui.end_row();
                }
            });
        });
    // Centre the map on the edge picked from the list.
    if let (Some((from, to)), Some(survey)) = (centre, studio.survey.clone()) {
        let at = |id: &str| {
            let i = survey.frames.iter().position(|f| f.frame_id == id)?;
            poses.world_from_vehicle.get(i).copied().flatten()
        };
        if let (Some(a), Some(b)) = (at(&from), at(&to)) {
            studio.view.centre_in_world = [(a.x + b.x) / 2.0, (a.y + b.y) / 2.0];
        }
    }
    if let Some((key, review, label)) = decision {
        studio.edit(EditKind::Edges, label, |e| e.review_edge(&key, review));
    }
}

pub(super) fn anchors_ui(studio: &mut Studio, ui: &mut egui::Ui) {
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
    let mut picked = None;
    egui::Grid::new("anchors").striped(true).show(ui, |ui| {
        for (i, a) in studio.project.editable.anchors.iter().enumerate() {
            let selected = studio.selection == Some(Selection::Anchor(i));
            if ui.selectable_label(selected, &a.frame_id).clicked() {
                picked = Some(i);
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
    if let Some(i) = picked {
        studio.select_and_show(Selection::Anchor(i));
    }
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

pub(super) fn initial_poses_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Initial poses");
    let Some(survey) = studio.survey.clone() else {
        return;
    };
    let queries: Vec<(usize, String)> = survey
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.role == timtam_core::Role::Query)
        .map(|(i, f)| match &f.level {
            Some(level) => (i, format!("{} ({level})", f.frame_id)),
            None => (i, f.frame_id.clone()),
        })
        .collect();
    let before = studio.initial_pose_frame;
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
    if studio.initial_pose_frame != before
        && let Some(f) = studio.initial_pose_frame.and_then(|i| survey.frames.get(i))
    {
        // The query's level, centred on where its coarse pose (if any) puts it.
        studio.show_place(&crate::studio::focus::Place {
            level: Some(f.level.clone()),
            at_in_world: f.coarse.map(|c| c.translation()),
        });
    }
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

pub(super) fn selection_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some(sel) = studio.selection.clone() else {
        return;
    };
    let Some(survey) = studio.survey.clone() else {
        return;
    };
    ui.heading("Selected");
    match sel {
        Selection::Marker(id) => {
            ui.label(format!("survey mark {id}"));
        }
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
                if f.role == timtam_core::Role::Reference {
                    super::curation::frame_exclusion_ui(studio, ui, &f.frame_id);
                }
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
                            sigma: None,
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
        Selection::Edge(key) => {
            ui.label(format!("{} {} to {}", key.0.name(), key.1, key.2));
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
