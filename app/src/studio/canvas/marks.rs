//! The survey marks overlay: each surveyed marker of the shown level drawn as its
//! square with its `+x` axis, coloured by what became of it (used, left out as
//! inconsistent, rejected, not seen), and where its sightings put it once the poses are
//! solved: a thin square per sighting (its spread is the residual), labelled with the
//! marker's id and median residual.

use super::super::{Selection, Studio, style};
use super::overlays::arrow;
use egui::{Align2, FontId, Painter, Pos2, Rect, Shape, Stroke};
use timtam_core::markers::{MarkerReport, MarkerStatus};

/// The colour of a marker's status.
pub fn marker_colour(status: &MarkerStatus) -> egui::Color32 {
    match status {
        MarkerStatus::Used => style::MARKER_USED,
        MarkerStatus::Inconsistent { .. } => style::MARKER_INCONSISTENT,
        MarkerStatus::Rejected => style::MARKER_REJECTED,
        MarkerStatus::NotSeen => style::MARKER_NOT_SEEN,
    }
}

/// One line about a marker: its status and residual.
pub fn marker_summary(report: &MarkerReport) -> String {
    let seen = format!("{} sightings", report.frames.len());
    match &report.status {
        MarkerStatus::Used => match report.residual_mm {
            Some(r) => format!("used, {seen}, {r:.1} mm"),
            None => format!("used, {seen}"),
        },
        MarkerStatus::Inconsistent { offset_m, .. } => {
            format!("left out: {:.0} mm off, {seen}", offset_m * 1e3)
        }
        MarkerStatus::Rejected => format!("rejected, {seen}"),
        MarkerStatus::NotSeen => "not seen whole".into(),
    }
}

pub(super) fn draw_marks(studio: &Studio, painter: &Painter, rect: Rect) {
    let (Some(survey), true) = (&studio.survey, studio.overlays.marks) else {
        return;
    };
    let level = studio.level_name();
    let to = |p: [f64; 2]| -> Pos2 { studio.view.screen_from_world(rect, p) };
    let reports = studio.poses.as_ref().and_then(|p| p.markers.as_ref());
    for marker in survey
        .markers
        .iter()
        .filter(|m| m.on_level(level.as_deref()))
    {
        let report =
            reports.and_then(|r| r.markers.iter().find(|m| m.marker_id == marker.marker_id));
        let colour = report.map_or(style::MARKER_NOT_SEEN, |r| marker_colour(&r.status));
        let corners: Vec<Pos2> = marker.corners_in_world().iter().map(|c| to(*c)).collect();
        painter.add(Shape::closed_line(corners, Stroke::new(2.0, colour)));
        let centre = to(marker.world_from_marker.translation());
        arrow(
            painter,
            centre,
            marker.world_from_marker.theta,
            16.0,
            Stroke::new(1.5, colour),
        );
        let label = match report.and_then(|r| r.residual_mm) {
            Some(r) => format!("{} ({r:.1} mm)", marker.marker_id),
            None => marker.marker_id.to_string(),
        };
        painter.text(
            centre + egui::vec2(10.0, -10.0),
            Align2::LEFT_BOTTOM,
            label,
            FontId::proportional(12.0),
            colour,
        );
        if studio.selection == Some(Selection::Marker(marker.marker_id)) {
            painter.circle_stroke(centre, 14.0, Stroke::new(2.0, style::HIGHLIGHT));
        }
    }
    // Where each sighting puts its tag under the solved poses.
    let (Some(poses), Some(reports)) = (studio.poses.as_ref(), reports) else {
        return;
    };
    for s in &reports.sightings {
        let frame = &survey.frames[s.frame];
        if frame.level != level {
            continue;
        }
        let Some(Some(world_from_vehicle)) = poses.world_from_vehicle.get(s.frame) else {
            continue;
        };
        let camera = survey.camera(frame);
        let corners: Option<Vec<Pos2>> = s
            .corners_px
            .iter()
            .map(|p| camera.pixel_to_world(world_from_vehicle, *p).map(to))
            .collect();
        if let Some(corners) = corners {
            painter.add(Shape::closed_line(
                corners,
                Stroke::new(1.0, style::MARKER_SIGHTING),
            ));
        }
    }
}
