//! The timeline: the mosaic after frame N, with play and pause. Play replays the
//! build: one build that adds the frames as the timeline plays (pausing when paused),
//! so what the slider says is what the map shows; a step back rebuilds to that frame.
//! A map of several runs, built in one piece, has no timeline.

use super::super::Studio;
use super::super::jobs::JobKind;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The timeline: which state of the accumulating mosaic is shown.
#[derive(Clone, Debug, Default)]
pub struct Timeline {
    /// Frames the user asked to see (None: all).
    pub target: Option<usize>,
    pub playing: bool,
    /// How far the running replay may build; `None` when no replay runs.
    pub pace: Option<Arc<AtomicUsize>>,
}

pub fn timeline_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::bottom("timeline").show(ui, |ui| {
        ui.horizontal(|ui| {
            // A map of several runs is built in one piece (each run registered to the
            // map before it): there is no frame N of it to show.
            if studio.project.editable.map_runs.iter().any(|r| r.shown) {
                ui.add_enabled(false, egui::Button::new("Play"));
                ui.label(
                    "The timeline replays the survey's own build: the map holds later runs. Hide them (View > Runs of the map) to replay it.",
                );
                return;
            }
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
            let replaying =
                studio.timeline.pace.is_some() && studio.jobs.is_running(JobKind::Build);
            let play = if studio.timeline.playing {
                "Pause"
            } else {
                "Play"
            };
            if ui.add_enabled(total > 0, egui::Button::new(play)).clicked() {
                studio.timeline.playing = !studio.timeline.playing;
                if studio.timeline.playing && !replaying {
                    // From the start when the whole map is shown, else from here.
                    let from = studio.timeline.target.filter(|&n| n < total).unwrap_or(0);
                    studio.timeline.target = Some(from);
                    studio.start_replay(from);
                }
            }
            // While a build runs the slider shows what the map shows.
            let mut n = if studio.jobs.is_running(JobKind::Build) {
                shown
            } else {
                studio.timeline.target.unwrap_or(shown)
            };
            let slider = egui::Slider::new(&mut n, 0..=total.max(1)).text("frames in the mosaic");
            let response = ui.add_enabled(total > 0, slider);
            if response.drag_stopped() || (response.changed() && !response.dragged()) {
                studio.timeline.target = (n < total).then_some(n);
                match &studio.timeline.pace {
                    // Forward in a replay: the same build goes on to there.
                    Some(pace) if replaying && n >= shown => {
                        pace.store(n, Ordering::Relaxed);
                        studio.timeline.playing = false;
                    }
                    _ => {
                        studio.timeline.playing = false;
                        studio.start_build(Some(n));
                    }
                }
            }
            ui.label(format!("showing the mosaic after frame {shown} of {total}"));
        });
    });
}

impl Studio {
    /// Starts a replay: one build of every frame that goes as far as `pace` allows,
    /// which the timeline moves on while it plays.
    pub fn start_replay(&mut self, from: usize) {
        let pace = Arc::new(AtomicUsize::new(from));
        self.timeline.pace = Some(pace.clone());
        self.start_build_paced(None, Some(pace));
    }

    /// Playback: while playing, the replay's build may go a few frames further each
    /// painted frame (about four seconds for the whole survey); it ends when the
    /// replay has added every frame.
    pub(in crate::studio) fn advance_timeline(&mut self) {
        if !self.timeline.playing {
            return;
        }
        let Some(pace) = &self.timeline.pace else {
            return;
        };
        if !self.jobs.is_running(JobKind::Build) {
            // The replay finished (or failed, which the job reports).
            self.timeline.playing = false;
            self.timeline.pace = None;
            self.timeline.target = None;
            return;
        }
        let total = self.map.frames_total;
        let shown = self.building.as_ref().map_or(0, |b| b.frames_done);
        let allowed = pace.load(Ordering::Relaxed);
        // Not further ahead of what is drawn than one step: the slider says what is seen.
        if allowed <= shown + (total / 240).max(1) {
            pace.store(
                (allowed + (total / 240).max(1)).min(total),
                Ordering::Relaxed,
            );
        }
    }
}
