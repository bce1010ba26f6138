//! Windows over the canvas: the survey's problems, the messages, and toasts.

use super::super::{Studio, style};
use egui::RichText;

pub fn problems_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let mut open = studio.show_problems;
    egui::Window::new("Survey problems")
        .open(&mut open)
        .default_width(520.0)
        .default_pos(egui::pos2(60.0, 60.0))
        .show(ctx, |ui| {
            if studio.problem_count() == 0 {
                ui.label("None.");
            }
            egui::ScrollArea::vertical()
                .max_height(300.0)
                .show(ui, |ui| {
                    for p in &studio.survey_problems {
                        ui.label(RichText::new(p).monospace());
                    }
                    if !studio.pose_problems.is_empty() {
                        ui.separator();
                        ui.strong("Reference poses");
                        for p in &studio.pose_problems {
                            ui.label(RichText::new(p).monospace());
                        }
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
        .default_pos(egui::pos2(90.0, 90.0))
        .show(ctx, |ui| {
            egui::ScrollArea::vertical()
                .max_height(300.0)
                .show(ui, |ui| {
                    for n in studio.notifications.iter().rev() {
                        let colour = if n.error {
                            style::ERROR
                        } else {
                            style::WEAK_TEXT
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
                        style::ERROR
                    } else {
                        ui.visuals().text_color()
                    };
                    ui.colored_label(colour, text);
                });
            }
        });
    ctx.request_repaint_after(std::time::Duration::from_millis(500));
}
