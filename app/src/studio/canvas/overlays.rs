//! What the canvas draws over the map: the mosaic layers from tile textures, then the
//! overlays, each its own function over the shown level (trajectories, footprints, the
//! pose graph coloured by the selected scan, access points, refinement results, anchors,
//! an imported graph, initial poses, the drag in progress, the measure line).

use super::super::display::Layer;
use super::super::{Selection, Studio, style};
use super::DragKind;
use egui::{Align2, Color32, FontId, Pos2, Rect, Shape, Stroke, pos2, vec2};
use timtam_core::Pose2;
use timtam_core::survey::{Role, Survey};

pub(super) fn arrow(painter: &egui::Painter, from: Pos2, theta: f64, length: f32, stroke: Stroke) {
    let dir = vec2(theta.cos() as f32, -(theta.sin() as f32));
    let tip = from + dir * length;
    painter.line_segment([from, tip], stroke);
    let back = -dir * (length * 0.35).min(9.0);
    let side = vec2(-dir.y, dir.x) * (length * 0.2).min(5.0);
    painter.add(Shape::convex_polygon(
        vec![tip, tip + back + side, tip + back - side],
        stroke.color,
        Stroke::NONE,
    ));
}

pub(super) fn draw_layers(
    studio: &mut Studio,
    ctx: &egui::Context,
    painter: &egui::Painter,
    rect: Rect,
) {
    let view = studio.view;
    let level_index = studio.level;
    let layers = studio.layers.clone();
    let map = studio.shown_map();
    let Some(level) = map.levels.get_mut(level_index) else {
        return;
    };
    // A quarter-resolution texture once a mosaic pixel is under half a point.
    let points_per_pixel = level.resolution_m / view.metres_per_point;
    let quarter = points_per_pixel < 0.5;
    let keys: Vec<(i64, i64)> = level.tiles.keys().copied().collect();
    for layer in Layer::ALL {
        let layer_style = *layers.style(layer);
        if !layer_style.visible || layer_style.opacity <= 0.0 {
            continue;
        }
        let tint = Color32::WHITE.gamma_multiply(layer_style.opacity);
        for &key in &keys {
            let [x0, y_top, x1, y_bottom] = level.tile_world_rect(key);
            let screen = Rect::from_min_max(
                view.screen_from_world(rect, [x0, y_top]),
                view.screen_from_world(rect, [x1, y_bottom]),
            );
            if !screen.intersects(rect) {
                continue;
            }
            if let Some(texture) = level.texture(ctx, key, layer, quarter, layers.weight_range) {
                painter.image(
                    texture.id(),
                    screen,
                    Rect::from_min_max(pos2(0.0, 0.0), pos2(1.0, 1.0)),
                    tint,
                );
            }
        }
    }
    // The back's relief over the mosaic, where the map has one.
    if layers.relief.visible
        && layers.relief.opacity > 0.0
        && let Some((texture, [x0, y_top, x1, y_bottom])) =
            level.relief_texture(ctx, layers.relief_range_mm)
    {
        let screen = Rect::from_min_max(
            view.screen_from_world(rect, [x0, y_top]),
            view.screen_from_world(rect, [x1, y_bottom]),
        );
        painter.image(
            texture.id(),
            screen,
            Rect::from_min_max(pos2(0.0, 0.0), pos2(1.0, 1.0)),
            Color32::WHITE.gamma_multiply(layers.relief.opacity),
        );
    }
}

pub(super) fn viridis32(t: f64) -> Color32 {
    let [r, g, b] = timtam_core::colormap::viridis(t.clamp(0.0, 1.0));
    Color32::from_rgb(r, g, b)
}

/// What every overlay draws with: the studio, the survey, where to paint, and the
/// shown level's name and placed reference frames.
struct Overlay<'a> {
    studio: &'a Studio,
    survey: &'a Survey,
    painter: &'a egui::Painter,
    rect: Rect,
    level: Option<String>,
    placed: Vec<(usize, Pose2)>,
}

impl Overlay<'_> {
    fn to(&self, p: [f64; 2]) -> Pos2 {
        self.studio.view.screen_from_world(self.rect, p)
    }

    /// Whether an item of `level` is drawn in its own colours on the shown level:
    /// `Some(true)` where it belongs here (or to no level known, like a ramp),
    /// `Some(false)` (greyed) elsewhere, `None` (not drawn) elsewhere when other levels
    /// are hidden.
    fn own_level(&self, level: Option<&Option<String>>) -> Option<bool> {
        match level {
            Some(l) if *l != self.level => {
                self.studio.overlays.other_levels_greyed.then_some(false)
            }
            _ => Some(true),
        }
    }

    /// `colour` on the item's own level, greyed elsewhere, `None` where hidden.
    fn on_level(&self, level: Option<&Option<String>>, colour: Color32) -> Option<Color32> {
        self.own_level(level)
            .map(|own| if own { colour } else { style::OTHER_LEVEL })
    }

    /// The level of a pose-graph gallery, where known.
    fn gallery_level(&self, gallery: Option<&str>) -> Option<&Option<String>> {
        self.studio.gallery_level(gallery)
    }
}

/// Every overlay that is switched on, in drawing order.
pub(super) fn draw_overlays(studio: &Studio, painter: &egui::Painter, rect: Rect) {
    let Some(survey) = &studio.survey else {
        return;
    };
    let o = Overlay {
        studio,
        survey,
        painter,
        rect,
        level: studio.level_name(),
        placed: studio.placed_frames(),
    };
    let draws: [fn(&Overlay); 12] = [
        draw_odometry,
        draw_footprints,
        draw_anchored,
        draw_edges,
        draw_graph,
        draw_access_points,
        draw_results,
        draw_anchors,
        draw_imported,
        draw_initial_poses,
        draw_drag,
        draw_measure,
    ];
    for draw in draws {
        draw(&o);
    }
    super::marks::draw_marks(studio, painter, rect);
    super::runs::draw_map_runs(studio, painter, rect);
}

fn draw_odometry(o: &Overlay) {
    let (studio, survey, painter, level) = (o.studio, o.survey, o.painter, &o.level);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.odometry {
        let mut frames: Vec<&timtam_core::Frame> = survey
            .frames
            .iter()
            .filter(|f| f.role == Role::Reference && f.level == *level)
            .collect();
        frames.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let pts: Vec<Pos2> = frames
            .iter()
            .filter_map(|f| f.odom.map(|o| to([o.x, o.y])))
            .collect();
        painter.add(Shape::line(pts, Stroke::new(1.5, style::ODOMETRY)));
    }
}

fn draw_footprints(o: &Overlay) {
    let (studio, survey, painter, placed) = (o.studio, o.survey, o.painter, &o.placed);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.footprints {
        for (i, pose) in placed.iter() {
            if let Some(f) = survey.frames.get(*i) {
                let cam = survey.camera(f);
                let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
                let border = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
                let pts: Vec<Pos2> = border
                    .iter()
                    .filter_map(|px| cam.pixel_to_world(pose, *px).map(to))
                    .collect();
                if pts.len() == 4 {
                    painter.add(Shape::closed_line(pts, Stroke::new(0.8, style::FOOTPRINT)));
                }
            }
        }
    }
}

fn draw_anchored(o: &Overlay) {
    let (studio, survey, painter, placed) = (o.studio, o.survey, o.painter, &o.placed);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.anchored {
        // One polyline per stretch of consecutive frames (a jump means another leg).
        let mut by_time = placed.clone();
        by_time.sort_by(|a, b| {
            let t = |i: usize| survey.frames.get(i).map(|f| f.time_s).unwrap_or(0.0);
            t(a.0).total_cmp(&t(b.0))
        });
        let mut run: Vec<Pos2> = Vec::new();
        let mut last: Option<Pose2> = None;
        for (_, p) in &by_time {
            if last.is_some_and(|l| l.distance(p) > 3.0) {
                painter.add(Shape::line(
                    std::mem::take(&mut run),
                    Stroke::new(2.0, style::ANCHORED),
                ));
            }
            run.push(to([p.x, p.y]));
            last = Some(*p);
        }
        painter.add(Shape::line(run, Stroke::new(2.0, style::ANCHORED)));
        if let Some(Selection::Frame(i)) = &studio.selection
            && let Some((_, p)) = placed.iter().find(|(j, _)| j == i)
        {
            painter.circle_stroke(to([p.x, p.y]), 7.0, Stroke::new(2.0, style::HIGHLIGHT));
        }
    }
}

/// The colour of a pose-solve edge: by its residual in sigmas, grey when rejected.
pub fn edge_colour(e: &timtam_core::anchors::EdgeResidual) -> Color32 {
    use timtam_core::anchors::EdgeReview;
    match e.review {
        Some(EdgeReview::Rejected) => style::EXCLUDED,
        _ if e.normalised > timtam_core::anchors::CAUCHY_SCALE => style::EDGE_DISAGREES,
        _ if e.normalised > 1.0 => style::EDGE_STRAINED,
        _ => style::EDGE_AGREES,
    }
}

/// Registration edges (and odometry edges that disagree) between the solved poses of
/// their frames, on the current level.
fn draw_edges(o: &Overlay) {
    use timtam_core::anchors::EdgeKind;
    let (studio, survey, painter) = (o.studio, o.survey, o.painter);
    let (true, Some(poses)) = (studio.overlays.edges, studio.poses.as_ref()) else {
        return;
    };
    let index: std::collections::HashMap<&str, usize> = survey
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.level == o.level)
        .map(|(i, f)| (f.frame_id.as_str(), i))
        .collect();
    let at = |id: &str| {
        let i = *index.get(id)?;
        poses.world_from_vehicle.get(i).copied().flatten()
    };
    let selected = match &studio.selection {
        Some(Selection::Edge(key)) => Some(key),
        _ => None,
    };
    for e in &poses.edges {
        if e.kind == EdgeKind::Odometry && !e.disagrees() && e.review.is_none() {
            continue;
        }
        let (Some(a), Some(b)) = (at(&e.from), at(&e.to)) else {
            continue;
        };
        let width = if selected == Some(&e.key()) { 4.0 } else { 1.5 };
        painter.line_segment(
            [o.to([a.x, a.y]), o.to([b.x, b.y])],
            Stroke::new(width, edge_colour(e)),
        );
    }
}

fn draw_graph(o: &Overlay) {
    let (studio, survey, painter) = (o.studio, o.survey, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.graph
        && let Some(g) = &survey.graph
    {
        let scan = studio.rssi.as_ref().and_then(|r| r.scans.get(studio.scan));
        let max_p = scan
            .map(|s| {
                s.likelihood
                    .probability
                    .iter()
                    .flatten()
                    .fold(0.0f64, |a, b| a.max(*b))
            })
            .unwrap_or(0.0);
        for &(a, b) in &g.edges {
            if let (Some(na), Some(nb)) = (g.nodes.get(a), g.nodes.get(b)) {
                // An edge between levels (a ramp's end) belongs to both.
                let (la, lb) = (
                    o.gallery_level(na.gallery.as_deref()),
                    o.gallery_level(nb.gallery.as_deref()),
                );
                let level = if la == lb { la } else { None };
                let Some(colour) = o.on_level(level, style::GRAPH_EDGE) else {
                    continue;
                };
                painter.line_segment(
                    [
                        to([na.position[0], na.position[1]]),
                        to([nb.position[0], nb.position[1]]),
                    ],
                    Stroke::new(1.0, colour),
                );
            }
        }
        for (i, n) in g.nodes.iter().enumerate() {
            let Some(own) = o.own_level(o.gallery_level(n.gallery.as_deref())) else {
                continue;
            };
            let colour = match scan {
                _ if !own => style::OTHER_LEVEL,
                Some(s) => match s.likelihood.probability.get(i).copied().flatten() {
                    Some(p) if max_p > 0.0 => viridis32(p / max_p),
                    Some(_) => viridis32(0.0),
                    None => style::EXCLUDED,
                },
                None => style::GRAPH_NODE,
            };
            let pos = to([n.position[0], n.position[1]]);
            painter.circle_filled(pos, 4.0, colour);
            if scan.is_some_and(|s| s.likelihood.best_node == Some(i)) {
                painter.circle_stroke(pos, 7.0, Stroke::new(2.0, style::HIGHLIGHT));
            }
            if scan.is_some_and(|s| s.gt_node == Some(i)) {
                painter.circle_stroke(pos, 10.0, Stroke::new(1.5, style::TRUTH));
            }
        }
    }
}

fn draw_access_points(o: &Overlay) {
    let (studio, survey, painter) = (o.studio, o.survey, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    let v = &studio.view;
    if studio.overlays.access_points {
        let heard: Vec<&str> = survey
            .scans
            .get(studio.scan)
            .filter(|_| studio.rssi.is_some())
            .map(|scan| scan.readings.iter().map(|r| r.bssid.as_str()).collect())
            .unwrap_or_default();
        // Heard ones first: where labels would pile up (a junction), theirs are kept.
        let mut order: Vec<&timtam_core::survey::AccessPoint> =
            survey.access_points.iter().collect();
        order.sort_by_key(|ap| !heard.contains(&ap.bssid.as_str()));
        let mut labels = super::labels::LabelPlacer::default();
        for ap in order {
            let c = to([ap.position[0], ap.position[1]]);
            let is_heard = heard.contains(&ap.bssid.as_str());
            let own = if is_heard {
                style::AP_HEARD
            } else {
                style::AP_SILENT
            };
            let Some(colour) = o.on_level(o.gallery_level(Some(&ap.gallery)), own) else {
                continue;
            };
            painter.add(Shape::convex_polygon(
                vec![c + vec2(0.0, -7.0), c + vec2(6.0, 5.0), c + vec2(-6.0, 5.0)],
                colour,
                Stroke::new(1.0, style::OUTLINE),
            ));
            let n = [ap.normal[0], ap.normal[1]];
            if n[0].hypot(n[1]) > 1e-9 {
                let end = to([ap.position[0] + n[0], ap.position[1] + n[1]]);
                painter.line_segment([c, end], Stroke::new(1.0, colour));
            }
            if v.metres_per_point < 0.08 {
                labels.text(painter, c, &ap.bssid, FontId::monospace(10.0), colour);
            }
        }
    }
}

fn draw_results(o: &Overlay) {
    let (studio, painter, level) = (o.studio, o.painter, &o.level);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.results
        && let Some(run) = studio.current_run.and_then(|i| studio.project.runs.get(i))
    {
        let selected = match &studio.selection {
            Some(Selection::Result { index, .. }) => Some(*index),
            _ => None,
        };
        for (index, r) in run
            .results
            .iter()
            .enumerate()
            .filter(|(_, r)| r.level == *level)
        {
            let c = r.coarse;
            if selected == Some(index) {
                // The search window, in the coarse pose's axes.
                let [a, t] = [r.window[0], r.window[1]];
                let corners = [[-a, -t], [a, -t], [a, t], [-a, t]];
                let pts: Vec<Pos2> = corners.iter().map(|p| to(c.transform(*p))).collect();
                painter.add(Shape::closed_line(pts, Stroke::new(1.5, style::COARSE)));
            }
            arrow(
                painter,
                to([c.x, c.y]),
                c.theta,
                14.0,
                Stroke::new(2.0, style::COARSE),
            );
            let colour = if r.applied {
                style::APPLIED
            } else {
                style::NOT_APPLIED
            };
            arrow(
                painter,
                to(r.refined.translation()),
                r.refined.theta,
                14.0,
                Stroke::new(2.0, colour),
            );
            if let Some(g) = r.gt {
                painter.circle_stroke(to(g.translation()), 4.0, Stroke::new(1.5, style::HIGHLIGHT));
            }
            if selected == Some(index) {
                painter.circle_stroke(
                    to(r.refined.translation()),
                    9.0,
                    Stroke::new(2.0, style::HIGHLIGHT),
                );
            }
        }
    }
}

fn draw_anchors(o: &Overlay) {
    let (studio, painter) = (o.studio, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.anchors {
        for (i, a) in studio.project.editable.anchors.iter().enumerate() {
            let c = to([a.pose.x, a.pose.y]);
            let level = o
                .survey
                .frames
                .iter()
                .find(|f| f.frame_id == a.frame_id)
                .map(|f| &f.level);
            let Some(colour) = o.on_level(level, style::ANCHOR) else {
                continue;
            };
            match a.pose.theta {
                Some(t) => {
                    painter.circle_filled(c, 5.0, colour);
                    arrow(painter, c, t, 18.0, Stroke::new(2.0, colour));
                }
                None => {
                    painter.circle_filled(c, 5.0, colour);
                    painter.circle_stroke(c, 9.0, Stroke::new(1.0, colour));
                }
            }
            if studio.selection == Some(Selection::Anchor(i)) {
                painter.circle_stroke(c, 12.0, Stroke::new(2.0, style::HIGHLIGHT));
            }
        }
    }
}

fn draw_imported(o: &Overlay) {
    let (studio, painter) = (o.studio, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.imported
        && let Some((_, g)) = &studio.imported_graph
    {
        let colour = style::IMPORTED;
        for &(a, b) in &g.edges {
            if let (Some(na), Some(nb)) = (g.nodes.get(a), g.nodes.get(b)) {
                painter.line_segment(
                    [
                        to([na.position[0], na.position[1]]),
                        to([nb.position[0], nb.position[1]]),
                    ],
                    Stroke::new(1.0, colour),
                );
            }
        }
        for n in &g.nodes {
            painter.circle_filled(to([n.position[0], n.position[1]]), 2.5, colour);
        }
    }
}

fn draw_initial_poses(o: &Overlay) {
    let (studio, painter) = (o.studio, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if studio.overlays.initial_poses {
        // An operator's initial pose carries no sigmas: the fixed window is searched.
        let refine = &studio.project.editable.params.refine;
        for p in studio.project.editable.initial_poses.values() {
            let pose = Pose2::new(p[0], p[1], p[2]);
            window_outline(
                painter,
                &|q| to(pose.transform(q)),
                refine.axial_m,
                refine.traverse_m,
            );
            arrow(
                painter,
                to([p[0], p[1]]),
                p[2],
                22.0,
                Stroke::new(3.0, style::INITIAL_POSE),
            );
        }
    }
}

fn draw_drag(o: &Overlay) {
    let (studio, painter) = (o.studio, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if let Some(d) = &studio.drag {
        let (a, b) = (to(d.start_in_world), to(d.now_in_world));
        match d.kind {
            DragKind::PlaceAnchor => {
                painter.line_segment([a, b], Stroke::new(2.0, style::INITIAL_POSE));
            }
            DragKind::InitialPose => {
                painter.line_segment([a, b], Stroke::new(2.0, style::INITIAL_POSE));
                // The window the refinement will search from the pose being set.
                let (s, e) = (d.start_in_world, d.now_in_world);
                let pose = Pose2::new(s[0], s[1], super::tools::heading_of(s, e));
                let refine = &studio.project.editable.params.refine;
                window_outline(
                    painter,
                    &|q| to(pose.transform(q)),
                    refine.axial_m,
                    refine.traverse_m,
                );
            }
            DragKind::MoveAnchor(_) => {
                painter.circle_stroke(b, 8.0, Stroke::new(2.0, style::ANCHOR));
            }
            _ => {}
        }
    }
}

/// The search window `±axial × ±traverse` of a pose, dashed, `to` taking points in the
/// pose's frame to the screen.
pub(super) fn window_outline(
    painter: &egui::Painter,
    to: &dyn Fn([f64; 2]) -> Pos2,
    axial: f64,
    traverse: f64,
) {
    let corners = [
        [-axial, -traverse],
        [axial, -traverse],
        [axial, traverse],
        [-axial, traverse],
        [-axial, -traverse],
    ];
    let points: Vec<Pos2> = corners.iter().map(|c| to(*c)).collect();
    painter.extend(Shape::dashed_line(
        &points,
        Stroke::new(1.5, style::INITIAL_POSE),
        6.0,
        4.0,
    ));
}

fn draw_measure(o: &Overlay) {
    let (studio, painter) = (o.studio, o.painter);
    let to = |p: [f64; 2]| o.to(p);
    if let Some((a, b)) = studio.measure {
        let (pa, pb) = (to(a), to(b));
        painter.line_segment([pa, pb], Stroke::new(2.0, style::HIGHLIGHT));
        let d = Pose2::new(a[0], a[1], 0.0).distance(&Pose2::new(b[0], b[1], 0.0));
        painter.text(
            pb + vec2(8.0, 0.0),
            Align2::LEFT_CENTER,
            format!("{d:.3} m"),
            FontId::proportional(14.0),
            style::CANVAS_TEXT,
        );
    }
}
