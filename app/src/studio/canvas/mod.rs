//! The map canvas: world ↔ screen ([`view`]: north up, metres), pan and zoom around
//! the cursor, the mosaic layers drawn from tile textures and the overlays
//! ([`overlays`]), the tools ([`tools`]: select, anchor, initial pose, measure;
//! [`masks`]: drawing and editing mask polygons), and
//! the furniture ([`furniture`]: scale bar, north arrow, cursor readout, legends).

mod furniture;
mod labels;
mod marks;
mod masks;
mod overlays;
mod plan;
mod runs;
mod tools;
mod view;

pub use marks::{marker_colour, marker_summary};
pub use masks::mask_colour;
pub use overlays::edge_colour;
pub use view::{CanvasView, nice_length};

use super::{Studio, style};
use egui::Sense;

/// Which overlays are drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct Overlays {
    pub odometry: bool,
    pub anchored: bool,
    pub footprints: bool,
    pub graph: bool,
    pub access_points: bool,
    pub anchors: bool,
    pub initial_poses: bool,
    pub results: bool,
    pub imported: bool,
    /// The pose solve's registration edges, coloured by residual.
    pub edges: bool,
    /// Surveyed markers and where their sightings put them.
    pub marks: bool,
    /// Maps of several runs: the changes found and the later runs' automatic anchors.
    pub map_runs: bool,
    /// Anchors, pose-graph nodes and access points of other levels: greyed (true) or
    /// hidden.
    pub other_levels_greyed: bool,
}

impl Default for Overlays {
    fn default() -> Self {
        Self {
            odometry: false,
            anchored: true,
            footprints: false,
            graph: false,
            access_points: true,
            anchors: true,
            initial_poses: true,
            results: true,
            imported: true,
            edges: false,
            marks: true,
            map_runs: true,
            other_levels_greyed: true,
        }
    }
}

/// The canvas tools.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    Select,
    Anchor,
    InitialPose,
    Measure,
    /// Draw a mask polygon (of the studio's `mask_kind`), move its corners.
    Mask,
}

impl Tool {
    pub const ALL: [Tool; 5] = [
        Tool::Select,
        Tool::Anchor,
        Tool::InitialPose,
        Tool::Measure,
        Tool::Mask,
    ];

    pub fn label(&self) -> &'static str {
        match self {
            Tool::Select => "Select",
            Tool::Anchor => "Anchor",
            Tool::InitialPose => "Initial pose",
            Tool::Measure => "Measure",
            Tool::Mask => "Mask",
        }
    }

    pub fn hint(&self) -> &'static str {
        match self {
            Tool::Select => {
                "Click a frame, node, access point, anchor or result to inspect it; drag to pan."
            }
            Tool::Anchor => {
                "Click to anchor the nearest reference frame there (heading free); drag to set its heading; drag an anchor to move it; Delete removes the selected one."
            }
            Tool::InitialPose => {
                "Press at the position and drag towards the heading (the chosen query frame)."
            }
            Tool::Measure => "Drag to measure a distance.",
            Tool::Mask => {
                "Click the corners of a mask, then its first corner to close it (Esc cancels); drag a corner, or the mask, to move it."
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DragKind {
    Pan,
    PlaceAnchor,
    MoveAnchor(usize),
    InitialPose,
    Measure,
    /// A mask's corner: mask index, corner index in its outer ring.
    MoveCorner(usize, usize),
    /// A whole mask, by index.
    MoveMask(usize),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DragState {
    pub kind: DragKind,
    pub start_in_world: [f64; 2],
    pub now_in_world: [f64; 2],
}

/// The canvas itself.
pub fn canvas_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "Map canvas"));
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 0.0, style::CANVAS_BACKGROUND);
    studio.level = studio.level.min(studio.map.levels.len().saturating_sub(1));

    if studio.fit_pending {
        let level = studio.level;
        let bounds = studio
            .shown_map()
            .levels
            .get(level)
            .and_then(|l| l.world_bounds());
        if let Some(b) = bounds {
            studio.view.fit(rect, b);
            studio.fit_pending = false;
        }
    }

    // Zoom around the cursor; pan with the secondary or middle button (or the primary
    // in Select).
    if let Some(hover) = response.hover_pos() {
        let (scroll, zoom) = ui.input(|i| (i.smooth_scroll_delta.y, i.zoom_delta()));
        let factor = (scroll as f64 / 200.0).exp() * zoom as f64;
        if (factor - 1.0).abs() > 1e-6 {
            studio.view.zoom_around(rect, hover, factor);
        }
    }
    let pointer_world = response
        .interact_pointer_pos()
        .or(response.hover_pos())
        .map(|p| studio.view.world_from_screen(rect, p));
    let panning = response.dragged_by(egui::PointerButton::Secondary)
        || response.dragged_by(egui::PointerButton::Middle)
        || matches!(
            studio.drag,
            Some(DragState {
                kind: DragKind::Pan,
                ..
            })
        );
    if panning {
        let d = response.drag_delta();
        studio.view.centre_in_world[0] -= d.x as f64 * studio.view.metres_per_point;
        studio.view.centre_in_world[1] += d.y as f64 * studio.view.metres_per_point;
    }

    tools::tool_input(studio, &response, rect, pointer_world);

    overlays::draw_layers(studio, ui.ctx(), &painter, rect);
    plan::draw_plan(studio, &painter, rect);
    masks::draw_masks(studio, &painter, rect);
    overlays::draw_overlays(studio, &painter, rect);
    furniture::draw_furniture(studio, &painter, rect, response.hover_pos());
}
