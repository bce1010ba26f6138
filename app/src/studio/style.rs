//! The studio's design tokens: every colour the canvas, the panels and the plots use,
//! named for what it means. A colour that means the same thing (a refinement applied,
//! an anchor, an error) is the same token everywhere.

use egui::Color32;

/// The canvas behind the map.
pub const CANVAS_BACKGROUND: Color32 = Color32::from_rgb(18, 20, 24);
/// Backing of text and legends drawn over the map.
pub const CANVAS_PLATE: Color32 = Color32::from_black_alpha(150);
/// Highlight ring around what is selected; the scale bar, the measure line.
pub const HIGHLIGHT: Color32 = Color32::WHITE;
/// Plain text over the map.
pub const CANVAS_TEXT: Color32 = Color32::WHITE;
/// Light text of the furniture (legend labels).
pub const FURNITURE_LIGHT: Color32 = Color32::from_gray(200);

/// Odometry trajectory (before the anchors).
pub const ODOMETRY: Color32 = Color32::from_rgb(150, 150, 150);
/// Anchored trajectory (the solved reference poses).
pub const ANCHORED: Color32 = Color32::from_rgb(80, 200, 230);
/// Frame footprints on the ceiling.
pub const FOOTPRINT: Color32 = Color32::from_rgba_unmultiplied_const(120, 200, 255, 90);
/// Pose-graph edges.
pub const GRAPH_EDGE: Color32 = Color32::from_gray(110);
/// A pose-graph node with no scan selected.
pub const GRAPH_NODE: Color32 = Color32::from_gray(170);
/// A node the selected scan's localisation excluded.
pub const EXCLUDED: Color32 = Color32::from_gray(90);
/// Ground truth where it is not white (a scan's true node).
pub const TRUTH: Color32 = Color32::from_rgb(255, 90, 90);
/// An access point heard in the selected scan.
pub const AP_HEARD: Color32 = Color32::from_rgb(255, 210, 60);
/// An access point not heard.
pub const AP_SILENT: Color32 = Color32::from_rgb(200, 140, 40);
/// Outline of symbols drawn over the map.
pub const OUTLINE: Color32 = Color32::BLACK;
/// Coarse poses and their search window.
pub const COARSE: Color32 = Color32::from_rgb(255, 150, 60);
/// A refinement applied (and the final error in plots).
pub const APPLIED: Color32 = Color32::from_rgb(90, 220, 110);
/// A refinement not applied.
pub const NOT_APPLIED: Color32 = Color32::from_rgb(235, 70, 70);
/// Anchors.
pub const ANCHOR: Color32 = Color32::from_rgb(250, 230, 80);
/// Anchors, nodes and access points of a level other than the one shown.
pub const OTHER_LEVEL: Color32 = Color32::from_rgba_unmultiplied_const(90, 90, 110, 70);
/// A pose graph imported from g2o.
pub const IMPORTED: Color32 = Color32::from_rgb(230, 120, 255);
/// Operator's initial poses, and the drag that sets one.
pub const INITIAL_POSE: Color32 = Color32::from_rgb(230, 90, 230);
/// Points of a scatter plot.
pub const PLOT_POINTS: Color32 = Color32::from_rgb(120, 200, 255);
/// A threshold line in a plot.
pub const THRESHOLD: Color32 = Color32::LIGHT_RED;
/// A reference line in a plot (the success radius).
pub const REFERENCE_LINE: Color32 = Color32::GRAY;

/// Error text, and the label of a field in error.
pub const ERROR: Color32 = Color32::LIGHT_RED;
/// Secondary text (timestamps, notes).
pub const WEAK_TEXT: Color32 = Color32::GRAY;
/// Something that wants attention but is no error (a job running, the current scan).
pub const ATTENTION: Color32 = Color32::YELLOW;
/// Empty part of a gauge (the confidence bar).
pub const GAUGE_EMPTY: Color32 = Color32::from_gray(50);
/// A score-surface cell without a score.
pub const NO_SCORE: Color32 = Color32::from_gray(30);
/// Validity layer: valid and invalid pixels.
pub const VALID: Color32 = Color32::from_rgb(255, 255, 255);
pub const INVALID: Color32 = Color32::from_rgb(40, 40, 40);

/// A pose-solve edge within one sigma of the solution.
pub const EDGE_AGREES: Color32 = Color32::from_rgb(90, 220, 110);
/// Between one and three sigmas off.
pub const EDGE_STRAINED: Color32 = Color32::from_rgb(250, 200, 60);
/// More than three sigmas off: it disagrees with the rest.
pub const EDGE_DISAGREES: Color32 = Color32::from_rgb(240, 60, 60);

/// A `no_map` mask (no frame maps inside).
pub const MASK_NO_MAP: Color32 = Color32::from_rgb(240, 70, 70);
/// A `no_match` mask (refinement does not look inside).
pub const MASK_NO_MATCH: Color32 = Color32::from_rgb(250, 170, 40);
/// A frame a curator left out of the map.
pub const EXCLUDED_FRAME: Color32 = Color32::from_rgb(160, 160, 160);

/// A surveyed marker whose sightings anchor the map.
pub const MARKER_USED: Color32 = Color32::from_rgb(90, 220, 110);
/// A marker left out: its sightings disagree with the rest of the map.
pub const MARKER_INCONSISTENT: Color32 = Color32::from_rgb(240, 60, 60);
/// A marker a reviewer left out.
pub const MARKER_REJECTED: Color32 = Color32::from_rgb(160, 160, 160);
/// A surveyed marker no frame saw whole.
pub const MARKER_NOT_SEEN: Color32 = Color32::from_rgb(120, 170, 255);
/// Where one sighting puts its tag under the solved poses.
pub const MARKER_SIGHTING: Color32 = Color32::from_rgba_unmultiplied_const(255, 255, 255, 140);

/// A change between runs (its box and the `change` layer's cells).
pub const CHANGE: Color32 = Color32::from_rgb(255, 140, 0);
/// A later run's automatic anchor, kept; rejected or left out.
pub const AUTOMATIC_ANCHOR: Color32 = Color32::from_rgb(80, 220, 255);
pub const AUTOMATIC_ANCHOR_OUT: Color32 = Color32::from_rgb(150, 150, 150);
/// The mine plan's centrelines (dashed), walls and other lines.
pub const PLAN_CENTRELINE: Color32 = Color32::from_rgb(255, 120, 200);
pub const PLAN_WALL: Color32 = Color32::from_rgb(170, 190, 255);
pub const PLAN_OTHER: Color32 = Color32::from_gray(150);
/// A control point of the mine grid, and one named suspect.
pub const CONTROL_POINT: Color32 = Color32::from_rgb(120, 255, 200);
