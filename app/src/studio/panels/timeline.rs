//! The timeline: the mosaic after frame N, with play and pause.

use super::super::Studio;

/// The timeline: which state of the accumulating mosaic is shown.
#[derive(Clone, Debug, Default)]
pub struct Timeline {
    /// Frames the user asked to see (None: all).
    pub target: Option<usize>,
    pub playing: bool,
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
