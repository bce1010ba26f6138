//! The Import ROS 2 bag window: the bag's topics with their types and counts, a picker
//! for each topic the survey needs, the ceiling distance and keyframe spacing, the
//! survey folder, then a progress bar with cancel, and the import's report.

use super::super::import_bag::Listing;
use super::super::jobs::JobKind;
use super::super::{Studio, style};
use egui::RichText;
use timtam_core::bag::Topic;
use timtam_core::bag::import::{CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, ODOMETRY};
use timtam_core::survey::Role;

/// A combo box choosing one of `topics` of `types` (or none, where `optional`).
fn topic_picker_ui(
    ui: &mut egui::Ui,
    label: &str,
    topics: &[Topic],
    types: &[&str],
    optional: bool,
    chosen: &mut Option<String>,
) {
    ui.label(label);
    let shown = chosen.clone().unwrap_or_else(|| "(none)".into());
    egui::ComboBox::from_id_salt(label)
        .selected_text(shown)
        .width(260.0)
        .show_ui(ui, |ui| {
            if optional {
                ui.selectable_value(chosen, None, "(none)");
            }
            for t in topics
                .iter()
                .filter(|t| types.contains(&t.type_name.as_str()))
            {
                let text = format!("{} ({})", t.name, t.count);
                ui.selectable_value(chosen, Some(t.name.clone()), text);
            }
        });
    ui.end_row();
}

pub fn import_bag_window_ui(studio: &mut Studio, ctx: &egui::Context) {
    let Some(mut dialog) = studio.import_bag.take() else {
        return;
    };
    let importing = studio.bag_importing();
    let listing_running = studio.jobs.is_running(JobKind::ListBag);
    let progress = studio
        .jobs
        .running
        .iter()
        .find(|j| j.kind == JobKind::ImportBag)
        .map(|j| j.fraction());
    let mut open = true;
    let mut start = false;
    let mut cancel = false;
    let mut choose_out = false;
    egui::Window::new("Import ROS 2 bag")
        .id(egui::Id::unique("import_bag"))
        .open(&mut open)
        .default_width(620.0)
        .default_pos(egui::pos2(120.0, 90.0))
        .resizable(false)
        .show(ctx, |ui| {
            ui.horizontal(|ui| {
                ui.strong("Bag");
                ui.label(RichText::new(dialog.bag.display().to_string()).monospace());
            });
            match &dialog.listing {
                Listing::Pending => {
                    ui.horizontal(|ui| {
                        ui.spinner();
                        ui.label(if listing_running {
                            "reading the topics…"
                        } else {
                            "waiting for the topics"
                        });
                    });
                }
                Listing::Failed(e) => {
                    ui.colored_label(style::ERROR, e);
                }
                Listing::Listed(listing) => {
                    ui.label(
                        RichText::new(format!(
                            "{:.1} MB, {} topics",
                            listing.total_bytes as f64 / 1e6,
                            listing.topics.len()
                        ))
                        .color(style::WEAK_TEXT),
                    );
                    for w in &listing.warnings {
                        ui.colored_label(style::ERROR, w);
                    }
                    egui::Grid::new("bag_topics")
                        .striped(true)
                        .num_columns(3)
                        .show(ui, |ui| {
                            ui.strong("topic");
                            ui.strong("type");
                            ui.strong("messages");
                            ui.end_row();
                            for t in &listing.topics {
                                ui.label(RichText::new(&t.name).monospace());
                                ui.label(&t.type_name);
                                ui.label(t.count.to_string());
                                ui.end_row();
                            }
                        });
                }
            }
            ui.separator();
            let topics = dialog.topics().to_vec();
            ui.add_enabled_ui(!importing, |ui| {
                egui::Grid::new("bag_settings")
                    .num_columns(2)
                    .show(ui, |ui| {
                        let o = &mut dialog.options;
                        topic_picker_ui(
                            ui,
                            "Images",
                            &topics,
                            &[IMAGE, COMPRESSED_IMAGE],
                            false,
                            &mut o.image_topic,
                        );
                        topic_picker_ui(
                            ui,
                            "Camera info",
                            &topics,
                            &[CAMERA_INFO],
                            false,
                            &mut o.camera_info_topic,
                        );
                        topic_picker_ui(
                            ui,
                            "Odometry",
                            &topics,
                            &[ODOMETRY],
                            false,
                            &mut o.odom_topic,
                        );
                        topic_picker_ui(
                            ui,
                            "Ground truth",
                            &topics,
                            &[ODOMETRY],
                            true,
                            &mut o.gt_topic,
                        );
                        ui.label("Ceiling distance");
                        ui.add(
                            egui::DragValue::new(&mut o.ceiling_distance_m)
                                .range(0.05..=100.0)
                                .speed(0.01)
                                .suffix(" m"),
                        )
                        .on_hover_text("from the camera up to the ceiling");
                        ui.end_row();
                        ui.label("Keyframe every");
                        ui.horizontal(|ui| {
                            ui.add(
                                egui::DragValue::new(&mut o.keyframe_m)
                                    .range(0.0..=10.0)
                                    .speed(0.01)
                                    .suffix(" m"),
                            );
                            ui.label("or");
                            ui.add(
                                egui::DragValue::new(&mut dialog.keyframe_deg)
                                    .range(0.0..=90.0)
                                    .speed(0.1)
                                    .max_decimals(1)
                                    .suffix(" °"),
                            );
                            ui.label("of odometry travel");
                        });
                        ui.end_row();
                        let o = &mut dialog.options;
                        ui.label("Frames are");
                        ui.horizontal(|ui| {
                            ui.radio_value(&mut o.role, Role::Reference, "reference (to map)");
                            ui.radio_value(&mut o.role, Role::Query, "query (to localise)");
                        });
                        ui.end_row();
                        ui.label("Survey folder");
                        ui.horizontal(|ui| {
                            ui.add(
                                egui::TextEdit::singleline(&mut dialog.out).desired_width(380.0),
                            );
                            if ui.button("Choose…").clicked() {
                                choose_out = true;
                            }
                        });
                        ui.end_row();
                    });
            });
            ui.separator();
            ui.horizontal(|ui| {
                if let Some(fraction) = progress {
                    ui.add(
                        egui::ProgressBar::new(fraction)
                            .desired_width(300.0)
                            .text(format!("importing {:.0}%", fraction * 100.0)),
                    );
                    if ui.button("Cancel import").clicked() {
                        cancel = true;
                    }
                } else {
                    let not_ready = dialog.not_ready();
                    let button = ui.add_enabled(not_ready.is_none(), egui::Button::new("Import"));
                    if let Some(why) = not_ready {
                        button.on_disabled_hover_text(why);
                        ui.label(RichText::new(why).color(style::WEAK_TEXT));
                    } else if button.clicked() {
                        start = true;
                    }
                }
            });
            if let Some(e) = &dialog.error {
                ui.colored_label(style::ERROR, e);
            }
            if let Some(report) = &dialog.report {
                ui.label(report.describe());
                if !report.problems.is_empty() {
                    ui.label(format!(
                        "{} problems{}:",
                        report.problems.len() as u64 + report.problems_not_listed,
                        if report.problems_not_listed > 0 {
                            " (the first listed)"
                        } else {
                            ""
                        }
                    ));
                    egui::ScrollArea::vertical()
                        .max_height(140.0)
                        .show(ui, |ui| {
                            for p in &report.problems {
                                ui.label(RichText::new(p.to_string()).monospace().small());
                            }
                        });
                }
            }
        });
    studio.import_bag = open.then_some(dialog);
    if cancel || (!open && importing) {
        studio.jobs.cancel(JobKind::ImportBag);
    }
    if start {
        studio.run_bag_import();
    }
    if choose_out {
        studio.choose_path(crate::studio::dialogs::Purpose::BagOutput);
    }
}
