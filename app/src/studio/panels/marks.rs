//! The survey marks section of the Layers tab: every surveyed marker with what became
//! of it (used with its residual, left out as inconsistent, rejected, not seen), the
//! ids seen that are not surveyed, and for the selected marker the frames that saw it.
//! A reviewer rejects a marker or brings it back (with undo, like every edit); the
//! poses re-solve and the mosaic rebuilds.

use super::super::canvas::{marker_colour, marker_summary};
use super::super::project::EditKind;
use super::super::{Selection, Studio};
use egui::RichText;
use timtam_core::markers::MarkerStatus;

pub(super) fn marks_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some(survey) = studio.survey.clone() else {
        return;
    };
    if survey.markers.is_empty() {
        return;
    }
    ui.heading("Survey marks");
    let summary = studio.poses.as_ref().and_then(|p| p.markers.clone());
    let Some(summary) = summary else {
        ui.label(format!(
            "{} surveyed markers; not searched for yet.",
            survey.markers.len()
        ));
        return;
    };
    let used = summary
        .markers
        .iter()
        .filter(|m| m.status == MarkerStatus::Used)
        .count();
    ui.label(format!(
        "{used} of {} used: {} anchors from {} sightings in {} frames searched",
        summary.markers.len(),
        summary.anchors_used(),
        summary.sightings.len(),
        summary.frames_searched
    ));
    let mut decision: Option<(u32, bool)> = None;
    let mut picked: Option<u32> = None;
    egui::ScrollArea::vertical()
        .id_salt("marks")
        .max_height(180.0)
        .show(ui, |ui| {
            egui::Grid::new("marks").striped(true).show(ui, |ui| {
                for report in &summary.markers {
                    let id = report.marker_id;
                    let selected = studio.selection == Some(Selection::Marker(id));
                    let name = match &report.level {
                        Some(level) => format!("{id} ({level})"),
                        None => id.to_string(),
                    };
                    if ui
                        .selectable_label(
                            selected,
                            RichText::new(name).color(marker_colour(&report.status)),
                        )
                        .clicked()
                    {
                        picked = Some(id);
                    }
                    ui.label(marker_summary(report));
                    let rejected = studio.project.editable.rejected_markers.contains(&id);
                    if rejected {
                        if ui.small_button("Restore").clicked() {
                            decision = Some((id, false));
                        }
                    } else if report.status != MarkerStatus::NotSeen
                        && ui.small_button("Reject").clicked()
                    {
                        decision = Some((id, true));
                    }
                    ui.end_row();
                }
            });
        });
    if !summary.problems.is_empty() {
        ui.collapsing(
            format!("{} sightings not used", summary.problems.len()),
            |ui| {
                for p in summary.problems.iter().take(100) {
                    ui.label(format!(
                        "marker {} in {}: {}",
                        p.marker_id, p.frame_id, p.reason
                    ));
                }
            },
        );
    }
    if let Some(Selection::Marker(id)) = studio.selection
        && let Some(report) = summary.markers.iter().find(|m| m.marker_id == id)
        && !report.frames.is_empty()
    {
        ui.label(format!("seen by {}", report.frames.join(", ")));
    }
    if let Some(id) = picked {
        studio.overlays.marks = true;
        studio.select_and_show(Selection::Marker(id));
    }
    if let Some((id, reject)) = decision {
        let label = if reject {
            format!("Reject marker {id}")
        } else {
            format!("Restore marker {id}")
        };
        studio.edit(EditKind::Markers, &label, |e| {
            if reject {
                e.rejected_markers.insert(id);
            } else {
                e.rejected_markers.remove(&id);
            }
        });
    }
}
