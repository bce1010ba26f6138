//! The overlay of a map of several runs: each change between runs on the shown level
//! as an orange box with its run and area, and each later run's registered frames as
//! small diamonds, cyan where they anchor the run, grey where rejected or left out;
//! each start placed by hand as an arrow with the window its first frames search.

use super::super::{Studio, style};
use egui::{Align2, FontId, Painter, Pos2, Rect, Shape, Stroke};

pub(super) fn draw_map_runs(studio: &Studio, painter: &Painter, rect: Rect) {
    if !studio.overlays.map_runs {
        return;
    }
    let level = studio.level_name();
    let to = |p: [f64; 2]| -> Pos2 { studio.view.screen_from_world(rect, p) };
    draw_run_starts(studio, painter, &to, &level);
    let Some((runs, changes)) = &studio.map_runs.outcome else {
        return;
    };
    for run in runs.iter().skip(1) {
        let Some(registration) = &run.registration else {
            continue;
        };
        let rejected = studio
            .project
            .editable
            .map_runs
            .iter()
            .find(|r| std::path::Path::new(&run.survey) == r.survey)
            .map(|r| &r.rejected_automatic);
        let survey = studio
            .map_runs
            .surveys
            .get(std::path::Path::new(&run.survey));
        for f in &registration.frames {
            let on_level = survey
                .and_then(|s| s.frames.iter().find(|x| x.frame_id == f.frame_id))
                .is_none_or(|x| x.level == level);
            if !on_level || f.seed == "none" {
                continue;
            }
            let kept = f.anchor && !rejected.is_some_and(|r| r.contains(&f.frame_id));
            let colour = if kept {
                style::AUTOMATIC_ANCHOR
            } else {
                style::AUTOMATIC_ANCHOR_OUT
            };
            let c = to([f.refined.x, f.refined.y]);
            let r = 4.0;
            painter.add(Shape::convex_polygon(
                vec![
                    c + egui::vec2(0.0, -r),
                    c + egui::vec2(r, 0.0),
                    c + egui::vec2(0.0, r),
                    c + egui::vec2(-r, 0.0),
                ],
                if kept {
                    colour
                } else {
                    egui::Color32::TRANSPARENT
                },
                Stroke::new(1.0, colour),
            ));
        }
    }
    for change in changes.iter().filter(|c| c.level == level) {
        let a = to([change.x_min, change.y_max]);
        let b = to([change.x_max, change.y_min]);
        let r = Rect::from_two_pos(a, b);
        painter.rect_stroke(
            r,
            0.0,
            Stroke::new(2.0, style::CHANGE),
            egui::StrokeKind::Outside,
        );
        painter.rect_filled(r, 0.0, style::CHANGE.gamma_multiply(0.18));
        let galley = painter.layout_no_wrap(
            format!("changed, run {}, {:.1} m²", change.run + 1, change.area_m2),
            FontId::proportional(13.0),
            style::CHANGE,
        );
        let at =
            Align2::LEFT_BOTTOM.anchor_size(r.left_top() + egui::vec2(0.0, -3.0), galley.size());
        painter.rect_filled(at.expand(2.0), 2.0, egui::Color32::from_black_alpha(170));
        painter.galley(at.min, galley, style::CHANGE);
    }
}

/// The starts placed by hand: the placed frame's pose as an arrow labelled with its run,
/// inside the window the registration searches around it.
fn draw_run_starts(
    studio: &Studio,
    painter: &Painter,
    to: &dyn Fn([f64; 2]) -> Pos2,
    level: &Option<String>,
) {
    for (i, run) in studio.project.editable.map_runs.iter().enumerate() {
        let Some((_, p)) = &run.initial_pose else {
            continue;
        };
        if studio.run_start_frame(i).is_some_and(|(_, l)| l != *level) {
            continue;
        }
        let world_from_vehicle = timtam_core::Pose2::new(p[0], p[1], p[2]);
        let window = timtam_core::refine::sigma_window(
            &studio.project.editable.params.refine,
            &timtam_core::runs::initial_pose_sigma(0.0),
        );
        super::overlays::window_outline(
            painter,
            &|q| to(world_from_vehicle.transform(q)),
            window.axial_m,
            window.traverse_m,
        );
        let at = to([p[0], p[1]]);
        super::overlays::arrow(
            painter,
            at,
            p[2],
            22.0,
            Stroke::new(3.0, style::INITIAL_POSE),
        );
        painter.text(
            at + egui::vec2(8.0, 8.0),
            Align2::LEFT_TOP,
            format!("start of run {}", i + 2),
            FontId::proportional(12.0),
            style::INITIAL_POSE,
        );
    }
}
