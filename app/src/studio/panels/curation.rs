//! The Layers tab's curation section: the kind of mask the Mask tool draws, the masks
//! of the shown level (each to delete), the frames left out of the map (each to bring
//! back), and writing the edits to the survey's files. Every change is an undoable
//! edit that rebuilds the mosaic in the background.

use super::super::canvas::Tool;
use super::super::{Studio, style};
use egui::RichText;
use timtam_core::survey::MaskKind;

pub(super) fn curation_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Curation");
    ui.horizontal(|ui| {
        ui.label("Mask tool draws");
        ui.radio_value(&mut studio.mask_kind, MaskKind::NoMap, "no_map")
            .on_hover_text("no frame writes the mosaic inside (cables, ducts, a parked machine)");
        ui.radio_value(&mut studio.mask_kind, MaskKind::NoMatch, "no_match")
            .on_hover_text(
                "the mosaic stays; refinement and registration ignore it (surfaces that change)",
            );
    });
    if studio.tool == Tool::Mask && !studio.drawing.is_empty() {
        ui.label(
            RichText::new(format!(
                "drawing: {} corners (click the first, or Enter, to close; Esc drops it)",
                studio.drawing.len()
            ))
            .color(style::ATTENTION),
        );
    }
    let level = studio.level_name();
    let masks = studio.masks();
    let mut delete = None;
    let on_level: Vec<(usize, &timtam_core::survey::Mask)> = masks
        .iter()
        .enumerate()
        .filter(|(_, m)| m.on_level(level.as_deref()))
        .collect();
    if on_level.is_empty() {
        ui.label(RichText::new("No mask on this level.").color(style::WEAK_TEXT));
    }
    for (i, m) in on_level {
        ui.horizontal_wrapped(|ui| {
            let [x0, y0, x1, y1] = m.bounds();
            ui.colored_label(super::super::canvas::mask_colour(m.kind), m.kind.as_str());
            ui.label(format!(
                "{} corners, {:.1} x {:.1} m",
                m.rings.first().map_or(0, |r| r.len().saturating_sub(1)),
                x1 - x0,
                y1 - y0,
            ))
            .on_hover_text(format!("from ({x0:.2}, {y0:.2}) to ({x1:.2}, {y1:.2})"));
            if ui.small_button(format!("Delete mask {}", i + 1)).clicked() {
                delete = Some(i);
            }
        });
    }
    if let Some(i) = delete {
        studio.delete_mask(i);
    }
    let exclusions = studio.exclusions();
    if exclusions.is_empty() {
        ui.label(RichText::new("No frame left out.").color(style::WEAK_TEXT));
    } else {
        ui.label(format!("{} frames left out of the map:", exclusions.len()));
    }
    let mut bring_back = None;
    for e in &exclusions {
        ui.horizontal_wrapped(|ui| {
            ui.colored_label(style::EXCLUDED_FRAME, &e.frame_id);
            if !e.reason.is_empty() {
                ui.label(RichText::new(&e.reason).color(style::WEAK_TEXT));
            }
            if ui
                .small_button(format!("Bring back {}", e.frame_id))
                .clicked()
            {
                bring_back = Some(e.frame_id.clone());
            }
        });
    }
    if let Some(id) = bring_back {
        studio.set_excluded(&id, false, "");
    }
    let differs = studio
        .survey
        .as_ref()
        .is_some_and(|s| s.exclusions != exclusions || s.masks != masks);
    if ui
        .add_enabled(differs, egui::Button::new("Write to the survey"))
        .on_hover_text(
            "exclusions.csv and masks.geojson in the survey folder, each written atomically",
        )
        .clicked()
    {
        studio.write_curation();
    }
}

/// Below a selected reference frame: leave it out of the map, or bring it back.
pub(super) fn frame_exclusion_ui(studio: &mut Studio, ui: &mut egui::Ui, frame_id: &str) {
    let excluded = studio.exclusions().iter().any(|e| e.frame_id == frame_id);
    if excluded {
        if ui.button("Bring back into the map").clicked() {
            studio.set_excluded(frame_id, false, "");
        }
        return;
    }
    ui.horizontal(|ui| {
        let reason = ui.label("Reason");
        ui.add(egui::TextEdit::singleline(&mut studio.exclude_reason).desired_width(160.0))
            .labelled_by(reason.id);
        if ui.button("Exclude from the map").clicked() {
            let reason = std::mem::take(&mut studio.exclude_reason);
            studio.set_excluded(frame_id, true, &reason);
        }
    });
}
