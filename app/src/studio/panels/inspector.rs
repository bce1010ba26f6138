//! The inspector: one query beside the mosaic under its best fit, the score surface,
//! the confidence against the threshold, and the reviewer's verdict.

use super::super::project::{EditKind, Verdict, VerdictKind};
use super::super::{Selection, Studio, style};
use egui::{Color32, TextureHandle, TextureOptions};

/// Textures of the inspector's pictures (query, mosaic patch, score surface).
#[derive(Default)]
pub struct InspectorTextures {
    query: Option<TextureHandle>,
    mosaic: Option<TextureHandle>,
    surface: Option<TextureHandle>,
}

/// A verdict's note as it is being typed: it becomes one undoable edit when the field
/// loses focus.
#[derive(Clone, Debug, PartialEq)]
pub struct NoteDraft {
    pub run: usize,
    pub frame_id: String,
    pub text: String,
}

/// The inspector's own state: its textures and the note being typed.
#[derive(Default)]
pub struct InspectorPanel {
    textures: InspectorTextures,
    pub note_draft: Option<NoteDraft>,
}

impl InspectorPanel {
    /// Forgets the pictures (a new query is inspected); a note being typed stays.
    pub fn clear(&mut self) {
        self.textures = InspectorTextures::default();
    }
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
                        let t = &mut studio.inspector_panel.textures;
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
                    surface_ui(
                        ui,
                        ctx,
                        &mut studio.inspector_panel.textures,
                        &inspection.refinement,
                    );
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
            painter.rect_filled(bar, 2.0, style::GAUGE_EMPTY);
            let fill = egui::Rect::from_min_size(
                bar.min,
                egui::vec2(
                    bar.width() * result.confidence.clamp(0.0, 1.0) as f32,
                    bar.height(),
                ),
            );
            let colour = if result.applied {
                style::APPLIED
            } else {
                style::NOT_APPLIED
            };
            painter.rect_filled(fill, 2.0, colour);
            let tx = bar.left() + bar.width() * threshold.clamp(0.0, 1.0) as f32;
            painter.line_segment(
                [
                    egui::pos2(tx, bar.top() - 2.0),
                    egui::pos2(tx, bar.bottom() + 2.0),
                ],
                egui::Stroke::new(2.0, style::HIGHLIGHT),
            );
            egui::Grid::new("inspector_numbers")
                .striped(true)
                .show(ui, |ui| {
                    let row = |ui: &mut egui::Ui, name: &str, p: Option<timtam_core::Pose2>| {
                        ui.label(name);
                        match p {
                            Some(p) => {
                                ui.label(format!("{:.3}", p.x));
                                ui.label(format!("{:.3}", p.y));
                                ui.label(format!("{:.2}°", p.theta.to_degrees()));
                                match result.error_of(p) {
                                    Some(e) => ui.label(format!("{e:.3} m")),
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
                    if result.tracked.is_some() {
                        row(ui, "tracked", result.tracked);
                    }
                    row(ui, "refined", Some(result.refined));
                    row(ui, "ground truth", result.gt);
                });
            ui.label(format!(
                "searched ±{:.2} m along × ±{:.2} m across × ±{:.1}° around {}{}",
                result.window[0],
                result.window[1],
                result.window[2].to_degrees(),
                if result.tracked.is_some() {
                    "where the placed queries beside it in time put it (its coarse pose missed it)"
                } else {
                    "the coarse pose"
                },
                if result.second_look {
                    ", with a second look (four times the candidates to full resolution)"
                } else {
                    ""
                }
            ));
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

pub(super) fn surface_ui(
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
                        style::NO_SCORE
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
    painter.circle_stroke(cell(bx, by), 6.0, egui::Stroke::new(2.0, style::HIGHLIGHT));
    if let Some((_, rx, ry)) = s.runner_up {
        let c = cell(rx, ry);
        painter.add(egui::Shape::closed_line(
            vec![
                c + egui::vec2(0.0, -7.0),
                c + egui::vec2(6.0, 5.0),
                c + egui::vec2(-6.0, 5.0),
            ],
            egui::Stroke::new(2.0, style::TRUTH),
        ));
    }
}

pub(super) fn verdict_ui(studio: &mut Studio, ui: &mut egui::Ui, run: usize, frame_id: &str) {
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
        // The note is typed into a draft; leaving the field commits it as one edit.
        let draft = match studio.inspector_panel.note_draft.take() {
            Some(d) if d.run == run && d.frame_id == frame_id => d,
            _ => NoteDraft {
                run,
                frame_id: frame_id.to_string(),
                text: v.note.clone(),
            },
        };
        let mut text = draft.text;
        let label = ui.label("Note");
        let response = ui
            .add(
                egui::TextEdit::multiline(&mut text)
                    .hint_text("what the reviewer saw")
                    .desired_rows(2),
            )
            .labelled_by(label.id);
        if response.lost_focus() {
            let id = frame_id.to_string();
            let kind = v.kind;
            studio.edit(EditKind::Verdicts, &format!("Note on {id}"), |e| {
                e.verdicts
                    .entry(run)
                    .or_default()
                    .insert(id, Verdict { kind, note: text });
            });
        } else {
            studio.inspector_panel.note_draft = Some(NoteDraft {
                run,
                frame_id: frame_id.to_string(),
                text,
            });
        }
    }
}
