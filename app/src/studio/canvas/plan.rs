//! The mine plan on the canvas: the lines of the shown level's layers (and of layers
//! on every level) under the overlays, centrelines dashed, walls solid, the rest thin,
//! with the plan's opacity; and the grid's control points with their ids.

use super::super::{Studio, style};
use egui::{Align2, Color32, FontId, Pos2, Rect, Stroke};
use timtam_core::plan::LayerKind;

pub(super) fn draw_plan(studio: &Studio, painter: &egui::Painter, rect: Rect) {
    let plan = &studio.mine_plan;
    if !plan.style.visible {
        return;
    }
    let level = studio.level_name();
    let view = &studio.view;
    let corner_a = view.world_from_screen(rect, rect.left_top());
    let corner_b = view.world_from_screen(rect, rect.right_bottom());
    let seen = [
        corner_a[0].min(corner_b[0]),
        corner_a[1].min(corner_b[1]),
        corner_a[0].max(corner_b[0]),
        corner_a[1].max(corner_b[1]),
    ];
    let alpha = |c: Color32| c.gamma_multiply(plan.style.opacity);
    for line in &plan.lines {
        if line.level.is_some() && line.level != level {
            continue;
        }
        let b = line.bounds;
        if b[2] < seen[0] || b[0] > seen[2] || b[3] < seen[1] || b[1] > seen[3] {
            continue;
        }
        let points: Vec<Pos2> = line
            .points_in_world
            .iter()
            .map(|p| view.screen_from_world(rect, *p))
            .collect();
        match line.kind {
            LayerKind::Centreline => {
                let stroke = Stroke::new(2.0, alpha(style::PLAN_CENTRELINE));
                painter.extend(egui::Shape::dashed_line(&points, stroke, 10.0, 6.0));
            }
            LayerKind::Wall => {
                painter.line(points, Stroke::new(1.6, alpha(style::PLAN_WALL)));
            }
            LayerKind::Other => {
                painter.line(points, Stroke::new(1.0, alpha(style::PLAN_OTHER)));
            }
        }
    }
    let (Some(grid), Some(survey)) = (&plan.grid, &studio.survey) else {
        return;
    };
    for (point, fit) in survey.control.iter().zip(&grid.control) {
        if point.level.is_some() && point.level != level {
            continue;
        }
        let at = view.screen_from_world(rect, point.point_in_survey);
        let colour = if fit.suspect {
            style::NOT_APPLIED
        } else {
            style::CONTROL_POINT
        };
        painter.circle_stroke(at, 6.0, Stroke::new(2.0, colour));
        painter.line_segment(
            [at + egui::vec2(-9.0, 0.0), at + egui::vec2(9.0, 0.0)],
            Stroke::new(1.0, colour),
        );
        painter.line_segment(
            [at + egui::vec2(0.0, -9.0), at + egui::vec2(0.0, 9.0)],
            Stroke::new(1.0, colour),
        );
        painter.text(
            at + egui::vec2(9.0, -9.0),
            Align2::LEFT_BOTTOM,
            &point.point_id,
            FontId::proportional(12.0),
            colour,
        );
    }
}
