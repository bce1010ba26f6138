//! The Layers tab's mine plan: the plan drawing (shown, opacity, what was read), the
//! grid with each control point's residual (a row centres the map on the point), and
//! the reference poses against the plan's centrelines, with the offset along the route
//! as a plot.

use super::super::dialogs::Purpose;
use super::super::{Studio, style};
use egui::RichText;

pub(super) fn plan_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Mine plan");
    ui.horizontal(|ui| {
        let s = &mut studio.mine_plan.style;
        ui.checkbox(&mut s.visible, "Plan");
        ui.add(egui::Slider::new(&mut s.opacity, 0.0..=1.0).text("opacity"));
    });
    ui.horizontal(|ui| {
        if ui.button("Open plan…").clicked() {
            studio.choose_path(Purpose::OpenPlan);
        }
        if let Some(p) = studio.mine_plan.loading() {
            ui.spinner();
            ui.label(format!("reading {}", file_name(p)));
        }
    });
    match &studio.mine_plan.plan {
        Some(plan) => {
            ui.label(format!(
                "{}: {} lines on {} layers",
                file_name(&plan.file),
                plan.lines.len(),
                plan.layers.iter().filter(|l| l.lines > 0).count()
            ));
            ui.horizontal_wrapped(|ui| {
                key(ui, style::PLAN_CENTRELINE, "centreline");
                key(ui, style::PLAN_WALL, "wall");
                key(ui, style::PLAN_OTHER, "other");
            });
            if !plan.report.skipped.is_empty() {
                ui.label(
                    RichText::new(format!("not read: {}", plan.report.skipped_text()))
                        .color(style::WEAK_TEXT),
                );
            }
            for w in &plan.report.warnings {
                ui.label(RichText::new(w).color(style::ATTENTION));
            }
        }
        None => {
            ui.label(
                RichText::new("No plan: File > Open plan…, or drop a DXF on the window.")
                    .color(style::WEAK_TEXT),
            );
        }
    }
    grid_ui(studio, ui);
    check_ui(studio, ui);
}

fn file_name(path: &std::path::Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

fn key(ui: &mut egui::Ui, colour: egui::Color32, label: &str) {
    let (rect, _) = ui.allocate_exact_size(egui::vec2(18.0, 10.0), egui::Sense::hover());
    ui.painter().line_segment(
        [rect.left_center(), rect.right_center()],
        egui::Stroke::new(2.0, colour),
    );
    ui.label(label);
}

/// The grid and its control points.
fn grid_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    if let Some(e) = &studio.mine_plan.grid_error {
        ui.label(RichText::new(format!("No grid: {e}")).color(style::ERROR));
        return;
    }
    let Some(grid) = studio.mine_plan.grid.clone() else {
        ui.label(
            RichText::new(
                "No grid: the survey has no control.csv (the plan is taken in the survey's frame).",
            )
            .color(style::WEAK_TEXT),
        );
        return;
    };
    ui.label(format!("Grid: {grid}"));
    let points: Vec<([f64; 2], Option<String>)> = studio
        .survey
        .as_ref()
        .map(|s| {
            s.control
                .iter()
                .map(|p| (p.point_in_survey, p.level.clone()))
                .collect()
        })
        .unwrap_or_default();
    let mut centre_on = None;
    egui::Grid::new("control_points")
        .striped(true)
        .num_columns(3)
        .show(ui, |ui| {
            ui.label(RichText::new("control point").strong());
            ui.label(RichText::new("residual").strong());
            ui.label(RichText::new("others' fit").strong());
            ui.end_row();
            for (i, c) in grid.control.iter().enumerate() {
                let text = if c.suspect {
                    RichText::new(&c.point_id).color(style::ERROR)
                } else {
                    RichText::new(&c.point_id)
                };
                if ui
                    .selectable_label(false, text)
                    .on_hover_text("centre the map on it")
                    .clicked()
                {
                    centre_on = points.get(i).cloned();
                }
                ui.label(format!("{:.1} mm", 1000.0 * c.residual_m));
                ui.label(match (c.left_out_residual_m, c.suspect) {
                    (Some(r), true) => format!("{:.1} mm  suspect", 1000.0 * r),
                    (Some(r), false) => format!("{:.1} mm", 1000.0 * r),
                    (None, _) => "—".into(),
                });
                ui.end_row();
            }
        });
    if let Some((at, level)) = centre_on {
        studio.view.centre_in_world = at;
        if let Some(i) = studio.shown_levels().iter().position(|l| l.level == level) {
            studio.level = i;
        }
    }
}

/// The reference poses against the centrelines.
fn check_ui(studio: &Studio, ui: &mut egui::Ui) {
    use egui_plot::{HLine, Legend, Plot, PlotPoints, Points};
    let Some(check) = &studio.mine_plan.check else {
        return;
    };
    for w in &check.warnings {
        ui.label(RichText::new(w).color(style::ATTENTION));
    }
    let t = &check.trajectory;
    if t.frames == 0 {
        ui.label(
            RichText::new("No reference pose has a centreline on its level.")
                .color(style::WEAK_TEXT),
        );
        return;
    }
    ui.label(format!(
        "Against the centrelines: {} frames, RMSE {:.3} m, mean {:+.3} m, max {:.3} m; {} stretches off the plan",
        t.frames,
        t.rmse_m,
        t.mean_offset_m,
        t.max_abs_offset_m,
        check.off_plan.len()
    ));
    let half_width = check
        .levels
        .iter()
        .map(|l| l.half_width_m)
        .fold(0.0f64, f64::max);
    let colours = [
        style::ANCHORED,
        style::APPLIED,
        style::COARSE,
        style::IMPORTED,
    ];
    Plot::new("plan_offset")
        .height(160.0)
        .legend(Legend::default().position(egui_plot::Corner::LeftBottom))
        .custom_x_axes(vec![
            egui_plot::AxisHints::new_x()
                .label("along the route (m)")
                .label_spacing(28.0..=44.0),
        ])
        .custom_y_axes(vec![
            egui_plot::AxisHints::new_y()
                .label("offset, left + (m)")
                .label_spacing(14.0..=22.0),
        ])
        .show(ui, |p| {
            for (i, level) in check.levels.iter().enumerate() {
                let points: PlotPoints = check
                    .poses
                    .iter()
                    .filter(|q| q.level == level.level)
                    .filter_map(|q| Some([q.along_m, q.offset_m?]))
                    .collect();
                let name = level.level.clone().unwrap_or_else(|| "route".into());
                p.points(
                    Points::new(name, points)
                        .radius(2.0)
                        .color(colours[i % colours.len()]),
                );
            }
            for w in [-half_width, half_width] {
                p.hline(HLine::new("gallery half-width", w).color(style::THRESHOLD));
            }
        });
}
