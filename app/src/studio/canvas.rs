//! The map canvas: world ↔ screen (north up, metres), pan and zoom around the cursor,
//! the mosaic layers drawn from tile textures, the overlays, the tools (select,
//! anchor, initial pose, measure), a scale bar, cursor coordinates and legends.

use super::display::Layer;
use super::project::EditKind;
use super::{Selection, Studio};
use egui::{Align2, Color32, FontId, Pos2, Rect, Sense, Shape, Stroke, pos2, vec2};
use timtam_core::Pose2;
use timtam_core::survey::{Anchor, AnchorPose, Role};

/// What part of the world the canvas shows: its centre and scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanvasView {
    pub centre_in_world: [f64; 2],
    pub metres_per_point: f64,
}

impl Default for CanvasView {
    fn default() -> Self {
        Self {
            centre_in_world: [0.0, 0.0],
            metres_per_point: 0.05,
        }
    }
}

impl CanvasView {
    pub fn screen_from_world(&self, rect: Rect, p: [f64; 2]) -> Pos2 {
        let c = rect.center();
        pos2(
            c.x + ((p[0] - self.centre_in_world[0]) / self.metres_per_point) as f32,
            c.y - ((p[1] - self.centre_in_world[1]) / self.metres_per_point) as f32,
        )
    }

    pub fn world_from_screen(&self, rect: Rect, p: Pos2) -> [f64; 2] {
        let c = rect.center();
        [
            self.centre_in_world[0] + (p.x - c.x) as f64 * self.metres_per_point,
            self.centre_in_world[1] - (p.y - c.y) as f64 * self.metres_per_point,
        ]
    }

    /// Zooms by `factor` (> 1 zooms in) keeping the world point under `anchor` fixed.
    pub fn zoom_around(&mut self, rect: Rect, anchor: Pos2, factor: f64) {
        let before = self.world_from_screen(rect, anchor);
        self.metres_per_point = (self.metres_per_point / factor).clamp(1e-4, 50.0);
        let after = self.world_from_screen(rect, anchor);
        self.centre_in_world[0] += before[0] - after[0];
        self.centre_in_world[1] += before[1] - after[1];
    }

    /// Shows `bounds` (`[x_min, y_min, x_max, y_max]`) whole, with a margin.
    pub fn fit(&mut self, rect: Rect, bounds: [f64; 4]) {
        let (w, h) = (
            (bounds[2] - bounds[0]).max(0.1),
            (bounds[3] - bounds[1]).max(0.1),
        );
        self.centre_in_world = [(bounds[0] + bounds[2]) / 2.0, (bounds[1] + bounds[3]) / 2.0];
        self.metres_per_point =
            (w / rect.width().max(1.0) as f64).max(h / rect.height().max(1.0) as f64) * 1.08;
    }
}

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
}

impl Tool {
    pub const ALL: [Tool; 4] = [Tool::Select, Tool::Anchor, Tool::InitialPose, Tool::Measure];

    pub fn label(&self) -> &'static str {
        match self {
            Tool::Select => "Select",
            Tool::Anchor => "Anchor",
            Tool::InitialPose => "Initial pose",
            Tool::Measure => "Measure",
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
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DragState {
    pub kind: DragKind,
    pub start_in_world: [f64; 2],
    pub now_in_world: [f64; 2],
}

const PICK_RADIUS_PT: f32 = 10.0;

fn arrow(painter: &egui::Painter, from: Pos2, theta: f64, length: f32, stroke: Stroke) {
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

/// A "nice" scale-bar length near `target` metres: 1, 2 or 5 × 10^k.
pub fn nice_length(target: f64) -> f64 {
    if !(target.is_finite() && target > 0.0) {
        return 1.0;
    }
    let k = target.log10().floor();
    let base = 10f64.powf(k);
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * base)
        .rfind(|v| *v <= target)
        .unwrap_or(base)
}

fn heading_of(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

impl Studio {
    /// The name of the level the canvas shows.
    pub fn level_name(&self) -> Option<String> {
        let levels = match &self.building {
            Some(b) if !b.levels.is_empty() => &b.levels,
            _ => &self.map.levels,
        };
        levels.get(self.level).and_then(|l| l.level.clone())
    }

    /// Reference frames on the shown level with their anchored poses.
    pub fn placed_frames(&self) -> Vec<(usize, Pose2)> {
        let (Some(survey), Some(poses)) = (&self.survey, &self.poses) else {
            return Vec::new();
        };
        let level = self.level_name();
        survey
            .frames
            .iter()
            .enumerate()
            .filter(|(_, f)| f.role == Role::Reference && f.level == level)
            .filter_map(|(i, _)| Some((i, poses.world_from_vehicle.get(i).copied().flatten()?)))
            .collect()
    }

    /// What "fit" shows: the level's reference frames (known before the mosaic is
    /// built) with a footprint's margin, else the mosaic's tiles.
    pub fn fit_bounds(&mut self) -> Option<[f64; 4]> {
        let placed = self.placed_frames();
        if !placed.is_empty() {
            let margin = 2.5;
            let mut b = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for (_, p) in &placed {
                b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
            }
            return Some([b[0] - margin, b[1] - margin, b[2] + margin, b[3] + margin]);
        }
        let level = self.level;
        self.shown_map()
            .levels
            .get(level)
            .and_then(|l| l.world_bounds())
    }

    fn nearest_frame(&self, p: [f64; 2]) -> Option<usize> {
        self.placed_frames()
            .into_iter()
            .min_by(|a, b| {
                let da = (a.1.x - p[0]).hypot(a.1.y - p[1]);
                let db = (b.1.x - p[0]).hypot(b.1.y - p[1]);
                da.total_cmp(&db)
            })
            .map(|(i, _)| i)
    }

    fn anchor_at(&self, rect: Rect, screen: Pos2) -> Option<usize> {
        self.project
            .editable
            .anchors
            .iter()
            .enumerate()
            .map(|(i, a)| {
                (
                    i,
                    self.view
                        .screen_from_world(rect, [a.pose.x, a.pose.y])
                        .distance(screen),
                )
            })
            .filter(|(_, d)| *d <= PICK_RADIUS_PT)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// Adds (or replaces) the anchor of the frame nearest `p`, or of the chosen one.
    fn place_anchor(&mut self, p: [f64; 2], theta: Option<f64>) {
        let Some(frame) = self.anchor_frame.or_else(|| self.nearest_frame(p)) else {
            self.notify_error("no reference frame to anchor on this level".into());
            return;
        };
        let Some(frame_id) = self
            .survey
            .as_ref()
            .and_then(|s| s.frames.get(frame))
            .map(|f| f.frame_id.clone())
        else {
            return;
        };
        let anchor = Anchor {
            frame_id: frame_id.clone(),
            pose: AnchorPose {
                x: p[0],
                y: p[1],
                theta,
            },
        };
        self.edit(
            EditKind::Anchors,
            &format!("Anchor {frame_id}"),
            |e| match e.anchors.iter_mut().find(|a| a.frame_id == frame_id) {
                Some(a) => *a = anchor,
                None => e.anchors.push(anchor),
            },
        );
        self.selection = self
            .project
            .editable
            .anchors
            .iter()
            .position(|a| a.frame_id == frame_id)
            .map(Selection::Anchor);
    }

    fn set_initial_pose(&mut self, p: [f64; 2], theta: f64) {
        let Some(frame_id) = self
            .initial_pose_frame
            .and_then(|i| self.survey.as_ref()?.frames.get(i))
            .map(|f| f.frame_id.clone())
        else {
            self.notify_error("choose a query frame for the initial pose".into());
            return;
        };
        self.edit(
            EditKind::InitialPoses,
            &format!("Initial pose of {frame_id}"),
            |e| {
                e.initial_poses
                    .insert(frame_id.clone(), [p[0], p[1], theta]);
            },
        );
    }

    /// Whatever is under a screen point, nearest first.
    fn pick(&self, rect: Rect, screen: Pos2) -> Option<Selection> {
        let mut best: Option<(f32, Selection)> = None;
        let mut consider = |world: [f64; 2], sel: Selection, view: &CanvasView| {
            let d = view.screen_from_world(rect, world).distance(screen);
            if d <= PICK_RADIUS_PT && best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                best = Some((d, sel));
            }
        };
        for (i, a) in self.project.editable.anchors.iter().enumerate() {
            consider([a.pose.x, a.pose.y], Selection::Anchor(i), &self.view);
        }
        if self.overlays.results
            && let Some(run) = self.current_run
            && let Some(r) = self.project.runs.get(run)
        {
            for (index, q) in r.results.iter().enumerate() {
                if q.level == self.level_name() {
                    consider(
                        [q.refined[0], q.refined[1]],
                        Selection::Result { run, index },
                        &self.view,
                    );
                }
            }
        }
        if let Some(survey) = &self.survey {
            if self.overlays.access_points {
                for (i, ap) in survey.access_points.iter().enumerate() {
                    consider(
                        [ap.position[0], ap.position[1]],
                        Selection::AccessPoint(i),
                        &self.view,
                    );
                }
            }
            if self.overlays.graph
                && let Some(g) = &survey.graph
            {
                for (i, n) in g.nodes.iter().enumerate() {
                    consider(
                        [n.position[0], n.position[1]],
                        Selection::Node(i),
                        &self.view,
                    );
                }
            }
        }
        for (i, p) in self.placed_frames() {
            consider([p.x, p.y], Selection::Frame(i), &self.view);
        }
        best.map(|(_, s)| s)
    }
}

/// The canvas itself.
pub fn canvas_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "Map canvas"));
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 0.0, Color32::from_rgb(18, 20, 24));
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

    tool_input(studio, &response, rect, pointer_world);

    draw_layers(studio, ui.ctx(), &painter, rect);
    draw_overlays(studio, &painter, rect);
    draw_furniture(studio, &painter, rect, response.hover_pos());
}

fn tool_input(
    studio: &mut Studio,
    response: &egui::Response,
    rect: Rect,
    pointer_world: Option<[f64; 2]>,
) {
    let Some(p) = pointer_world else {
        return;
    };
    if response.clicked() {
        match studio.tool {
            Tool::Select => {
                studio.selection = response
                    .interact_pointer_pos()
                    .and_then(|s| studio.pick(rect, s));
                if let Some(Selection::Result { run, index }) = studio.selection.clone() {
                    studio.start_inspect(run, index);
                }
            }
            Tool::Anchor => {
                let on_anchor = response
                    .interact_pointer_pos()
                    .and_then(|s| studio.anchor_at(rect, s));
                match on_anchor {
                    Some(i) => studio.selection = Some(Selection::Anchor(i)),
                    None => studio.place_anchor(p, None),
                }
            }
            Tool::InitialPose => {
                let theta = studio
                    .initial_pose_frame
                    .and_then(|i| studio.survey.as_ref()?.frames.get(i)?.coarse)
                    .map(|c| c.theta)
                    .unwrap_or(0.0);
                studio.set_initial_pose(p, theta);
            }
            Tool::Measure => studio.measure = None,
        }
    }
    if response.secondary_clicked()
        && studio.tool == Tool::Anchor
        && let Some(i) = response
            .interact_pointer_pos()
            .and_then(|s| studio.anchor_at(rect, s))
    {
        studio.delete_anchor(i);
    }
    if response.drag_started_by(egui::PointerButton::Primary) {
        let start_screen = response
            .ctx
            .input(|i| i.pointer.press_origin())
            .or(response.interact_pointer_pos())
            .unwrap_or(rect.center());
        let start = studio.view.world_from_screen(rect, start_screen);
        let kind = match studio.tool {
            Tool::Select => DragKind::Pan,
            Tool::Anchor => match studio.anchor_at(rect, start_screen) {
                Some(i) => DragKind::MoveAnchor(i),
                None => DragKind::PlaceAnchor,
            },
            Tool::InitialPose => DragKind::InitialPose,
            Tool::Measure => DragKind::Measure,
        };
        studio.drag = Some(DragState {
            kind,
            start_in_world: start,
            now_in_world: start,
        });
    }
    if let Some(d) = &mut studio.drag {
        d.now_in_world = p;
        if d.kind == DragKind::Measure {
            studio.measure = Some((d.start_in_world, d.now_in_world));
        }
    }
    if response.drag_stopped()
        && let Some(d) = studio.drag.take()
    {
        let (a, b) = (d.start_in_world, d.now_in_world);
        match d.kind {
            DragKind::Pan => {}
            DragKind::PlaceAnchor => studio.place_anchor(a, Some(heading_of(a, b))),
            DragKind::MoveAnchor(i) => {
                studio.edit(EditKind::Anchors, "Move anchor", |e| {
                    if let Some(anchor) = e.anchors.get_mut(i) {
                        anchor.pose.x = b[0];
                        anchor.pose.y = b[1];
                    }
                });
                studio.selection = Some(Selection::Anchor(i));
            }
            DragKind::InitialPose => studio.set_initial_pose(a, heading_of(a, b)),
            DragKind::Measure => studio.measure = Some((a, b)),
        }
    }
}

fn draw_layers(studio: &mut Studio, ctx: &egui::Context, painter: &egui::Painter, rect: Rect) {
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
        let style = *layers.style(layer);
        if !style.visible || style.opacity <= 0.0 {
            continue;
        }
        let tint = Color32::WHITE.gamma_multiply(style.opacity);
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
}

fn viridis32(t: f64) -> Color32 {
    let [r, g, b] = timtam_core::colormap::viridis(t.clamp(0.0, 1.0));
    Color32::from_rgb(r, g, b)
}

fn draw_overlays(studio: &Studio, painter: &egui::Painter, rect: Rect) {
    let v = &studio.view;
    let to = |p: [f64; 2]| v.screen_from_world(rect, p);
    let Some(survey) = &studio.survey else {
        return;
    };
    let level = studio.level_name();
    if studio.overlays.odometry {
        let mut frames: Vec<&timtam_core::Frame> = survey
            .frames
            .iter()
            .filter(|f| f.role == Role::Reference && f.level == level)
            .collect();
        frames.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let pts: Vec<Pos2> = frames
            .iter()
            .filter_map(|f| f.odom.map(|o| to([o.x, o.y])))
            .collect();
        painter.add(Shape::line(
            pts,
            Stroke::new(1.5, Color32::from_rgb(150, 150, 150)),
        ));
    }
    let placed = studio.placed_frames();
    if studio.overlays.footprints {
        for (i, pose) in &placed {
            if let Some(f) = survey.frames.get(*i) {
                let cam = survey.camera(f);
                let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
                let border = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
                let pts: Vec<Pos2> = border
                    .iter()
                    .filter_map(|px| cam.pixel_to_world(pose, *px).map(to))
                    .collect();
                if pts.len() == 4 {
                    painter.add(Shape::closed_line(
                        pts,
                        Stroke::new(0.8, Color32::from_rgba_unmultiplied(120, 200, 255, 90)),
                    ));
                }
            }
        }
    }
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
                    Stroke::new(2.0, Color32::from_rgb(80, 200, 230)),
                ));
            }
            run.push(to([p.x, p.y]));
            last = Some(*p);
        }
        painter.add(Shape::line(
            run,
            Stroke::new(2.0, Color32::from_rgb(80, 200, 230)),
        ));
        if let Some(Selection::Frame(i)) = &studio.selection
            && let Some((_, p)) = placed.iter().find(|(j, _)| j == i)
        {
            painter.circle_stroke(to([p.x, p.y]), 7.0, Stroke::new(2.0, Color32::WHITE));
        }
    }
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
                painter.line_segment(
                    [
                        to([na.position[0], na.position[1]]),
                        to([nb.position[0], nb.position[1]]),
                    ],
                    Stroke::new(1.0, Color32::from_gray(110)),
                );
            }
        }
        for (i, n) in g.nodes.iter().enumerate() {
            let colour = match scan {
                Some(s) => match s.likelihood.probability.get(i).copied().flatten() {
                    Some(p) if max_p > 0.0 => viridis32(p / max_p),
                    Some(_) => viridis32(0.0),
                    None => Color32::from_gray(90),
                },
                None => Color32::from_gray(170),
            };
            let pos = to([n.position[0], n.position[1]]);
            painter.circle_filled(pos, 4.0, colour);
            if scan.is_some_and(|s| s.likelihood.best_node == Some(i)) {
                painter.circle_stroke(pos, 7.0, Stroke::new(2.0, Color32::WHITE));
            }
            if scan.is_some_and(|s| s.gt_node == Some(i)) {
                painter.circle_stroke(pos, 10.0, Stroke::new(1.5, Color32::from_rgb(255, 90, 90)));
            }
        }
    }
    if studio.overlays.access_points {
        let heard: Vec<&str> = survey
            .scans
            .get(studio.scan)
            .filter(|_| studio.rssi.is_some())
            .map(|scan| scan.readings.iter().map(|r| r.bssid.as_str()).collect())
            .unwrap_or_default();
        for ap in &survey.access_points {
            let c = to([ap.position[0], ap.position[1]]);
            let is_heard = heard.contains(&ap.bssid.as_str());
            let colour = if is_heard {
                Color32::from_rgb(255, 210, 60)
            } else {
                Color32::from_rgb(200, 140, 40)
            };
            painter.add(Shape::convex_polygon(
                vec![c + vec2(0.0, -7.0), c + vec2(6.0, 5.0), c + vec2(-6.0, 5.0)],
                colour,
                Stroke::new(1.0, Color32::BLACK),
            ));
            let n = [ap.normal[0], ap.normal[1]];
            if n[0].hypot(n[1]) > 1e-9 {
                let end = to([ap.position[0] + n[0], ap.position[1] + n[1]]);
                painter.line_segment([c, end], Stroke::new(1.0, colour));
            }
            if v.metres_per_point < 0.08 {
                painter.text(
                    c + vec2(8.0, -8.0),
                    Align2::LEFT_BOTTOM,
                    &ap.bssid,
                    FontId::monospace(10.0),
                    colour,
                );
            }
        }
    }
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
            .filter(|(_, r)| r.level == level)
        {
            let c = Pose2::new(r.coarse[0], r.coarse[1], r.coarse[2]);
            if selected == Some(index) {
                // The search window, in the coarse pose's axes.
                let [a, t] = [r.window[0], r.window[1]];
                let corners = [[-a, -t], [a, -t], [a, t], [-a, t]];
                let pts: Vec<Pos2> = corners.iter().map(|p| to(c.transform(*p))).collect();
                painter.add(Shape::closed_line(
                    pts,
                    Stroke::new(1.5, Color32::from_rgb(255, 150, 60)),
                ));
            }
            arrow(
                painter,
                to([c.x, c.y]),
                c.theta,
                14.0,
                Stroke::new(2.0, Color32::from_rgb(255, 150, 60)),
            );
            let colour = if r.applied {
                Color32::from_rgb(90, 220, 110)
            } else {
                Color32::from_rgb(235, 70, 70)
            };
            arrow(
                painter,
                to([r.refined[0], r.refined[1]]),
                r.refined[2],
                14.0,
                Stroke::new(2.0, colour),
            );
            if let Some(g) = r.gt {
                painter.circle_stroke(to([g[0], g[1]]), 4.0, Stroke::new(1.5, Color32::WHITE));
            }
            if selected == Some(index) {
                painter.circle_stroke(
                    to([r.refined[0], r.refined[1]]),
                    9.0,
                    Stroke::new(2.0, Color32::WHITE),
                );
            }
        }
    }
    if studio.overlays.anchors {
        for (i, a) in studio.project.editable.anchors.iter().enumerate() {
            let c = to([a.pose.x, a.pose.y]);
            let colour = Color32::from_rgb(250, 230, 80);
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
                painter.circle_stroke(c, 12.0, Stroke::new(2.0, Color32::WHITE));
            }
        }
    }
    if studio.overlays.imported
        && let Some((_, g)) = &studio.imported_graph
    {
        let colour = Color32::from_rgb(230, 120, 255);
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
    if studio.overlays.initial_poses {
        for p in studio.project.editable.initial_poses.values() {
            arrow(
                painter,
                to([p[0], p[1]]),
                p[2],
                22.0,
                Stroke::new(3.0, Color32::from_rgb(230, 90, 230)),
            );
        }
    }
    if let Some(d) = &studio.drag {
        let (a, b) = (to(d.start_in_world), to(d.now_in_world));
        match d.kind {
            DragKind::PlaceAnchor | DragKind::InitialPose => {
                painter.line_segment([a, b], Stroke::new(2.0, Color32::from_rgb(230, 90, 230)));
            }
            DragKind::MoveAnchor(_) => {
                painter.circle_stroke(b, 8.0, Stroke::new(2.0, Color32::from_rgb(250, 230, 80)));
            }
            _ => {}
        }
    }
    if let Some((a, b)) = studio.measure {
        let (pa, pb) = (to(a), to(b));
        painter.line_segment([pa, pb], Stroke::new(2.0, Color32::from_rgb(255, 255, 255)));
        let d = (b[0] - a[0]).hypot(b[1] - a[1]);
        painter.text(
            pb + vec2(8.0, 0.0),
            Align2::LEFT_CENTER,
            format!("{d:.3} m"),
            FontId::proportional(14.0),
            Color32::WHITE,
        );
    }
}

/// Scale bar, north arrow, cursor coordinates, legends.
fn draw_furniture(studio: &mut Studio, painter: &egui::Painter, rect: Rect, hover: Option<Pos2>) {
    let mpp = studio.view.metres_per_point;
    let length = nice_length(mpp * 120.0);
    let px = (length / mpp) as f32;
    let base = rect.left_bottom() + vec2(16.0, -18.0);
    painter.rect_filled(
        Rect::from_min_size(base + vec2(-6.0, -22.0), vec2(px + 70.0, 30.0)),
        4.0,
        Color32::from_black_alpha(150),
    );
    painter.line_segment(
        [base, base + vec2(px, 0.0)],
        Stroke::new(3.0, Color32::WHITE),
    );
    for x in [0.0, px] {
        painter.line_segment(
            [base + vec2(x, -6.0), base + vec2(x, 2.0)],
            Stroke::new(2.0, Color32::WHITE),
        );
    }
    let label = if length >= 1.0 {
        format!("{length:.0} m")
    } else {
        format!("{:.0} cm", length * 100.0)
    };
    painter.text(
        base + vec2(px + 8.0, 0.0),
        Align2::LEFT_BOTTOM,
        label,
        FontId::proportional(13.0),
        Color32::WHITE,
    );
    // North up.
    let n = rect.right_top() + vec2(-28.0, 30.0);
    arrow(
        painter,
        n + vec2(0.0, 10.0),
        std::f64::consts::FRAC_PI_2,
        20.0,
        Stroke::new(2.0, Color32::WHITE),
    );
    painter.text(
        n + vec2(0.0, 14.0),
        Align2::CENTER_TOP,
        "N",
        FontId::proportional(12.0),
        Color32::WHITE,
    );

    if let Some(h) = hover {
        let w = studio.view.world_from_screen(rect, h);
        let level = studio.level;
        let values = studio
            .shown_map()
            .levels
            .get(level)
            .and_then(|l| l.sample(w[0], w[1]));
        let mut text = format!("x {:.2} m   y {:.2} m", w[0], w[1]);
        if let Some((m, v, wt)) = values {
            text.push_str(&format!("   M {m}  V {}  W {wt}", v as u8));
        }
        let pos = rect.right_bottom() + vec2(-12.0, -12.0);
        let galley_rect = painter.text(
            pos,
            Align2::RIGHT_BOTTOM,
            &text,
            FontId::monospace(12.0),
            Color32::WHITE,
        );
        painter.rect_filled(galley_rect.expand(4.0), 3.0, Color32::from_black_alpha(150));
        painter.text(
            pos,
            Align2::RIGHT_BOTTOM,
            text,
            FontId::monospace(12.0),
            Color32::WHITE,
        );
    }

    // Legends: the weight colour scale, the node probability scale.
    let mut y = rect.top() + 60.0;
    if studio.layers.style(Layer::Weight).visible {
        let (lo, hi) = studio.layers.weight_range;
        colour_bar(
            painter,
            pos2(rect.right() - 40.0, y),
            &format!("W {lo:.0}"),
            &format!("W {hi:.0}"),
            "weight",
        );
        y += 170.0;
    }
    if studio.overlays.graph && studio.rssi.is_some() {
        colour_bar(painter, pos2(rect.right() - 40.0, y), "0", "max", "P(node)");
        painter.circle_filled(
            pos2(rect.right() - 30.0, y + 150.0),
            4.0,
            Color32::from_gray(90),
        );
        painter.text(
            pos2(rect.right() - 36.0, y + 150.0),
            Align2::RIGHT_CENTER,
            "excluded",
            FontId::proportional(11.0),
            Color32::WHITE,
        );
    }
    if studio.map.levels.is_empty() && studio.building.is_none() {
        let text = if studio.survey.is_none() {
            "Open a survey (File > Open survey…) or drop its folder here"
        } else {
            "Building the mosaic…"
        };
        painter.text(
            rect.center(),
            Align2::CENTER_CENTER,
            text,
            FontId::proportional(18.0),
            Color32::from_gray(200),
        );
    }
}

fn colour_bar(painter: &egui::Painter, top: Pos2, low: &str, high: &str, title: &str) {
    let h = 120.0;
    let w = 14.0;
    painter.rect_filled(
        Rect::from_min_size(top + vec2(-70.0, -18.0), vec2(100.0, h + 36.0)),
        4.0,
        Color32::from_black_alpha(150),
    );
    let steps = 24;
    for k in 0..steps {
        let t0 = k as f32 / steps as f32;
        let r = Rect::from_min_size(
            top + vec2(0.0, h * (1.0 - t0) - h / steps as f32),
            vec2(w, h / steps as f32 + 0.5),
        );
        painter.rect_filled(r, 0.0, viridis32((t0 + 0.5 / steps as f32) as f64));
    }
    painter.text(
        top + vec2(-6.0, 0.0),
        Align2::RIGHT_TOP,
        high,
        FontId::proportional(11.0),
        Color32::WHITE,
    );
    painter.text(
        top + vec2(-6.0, h),
        Align2::RIGHT_BOTTOM,
        low,
        FontId::proportional(11.0),
        Color32::WHITE,
    );
    painter.text(
        top + vec2(w / 2.0, -4.0),
        Align2::CENTER_BOTTOM,
        title,
        FontId::proportional(11.0),
        Color32::WHITE,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_and_screen_round_trip_and_zoom_keeps_the_cursor_point() {
        let rect = Rect::from_min_size(pos2(0.0, 0.0), vec2(800.0, 600.0));
        let mut v = CanvasView {
            centre_in_world: [10.0, 5.0],
            metres_per_point: 0.02,
        };
        let p = [11.0, 4.0];
        let s = v.screen_from_world(rect, p);
        // North up: a point south of the centre is below it.
        assert!(s.y > rect.center().y && s.x > rect.center().x);
        let back = v.world_from_screen(rect, s);
        assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
        v.zoom_around(rect, s, 2.0);
        let still = v.world_from_screen(rect, s);
        assert!((still[0] - p[0]).abs() < 1e-6 && (still[1] - p[1]).abs() < 1e-6);
        assert!((v.metres_per_point - 0.01).abs() < 1e-12);
    }

    #[test]
    fn scale_bar_lengths_are_round() {
        assert_eq!(nice_length(3.7), 2.0);
        assert_eq!(nice_length(0.6), 0.5);
        assert_eq!(nice_length(120.0), 100.0);
        assert_eq!(nice_length(f64::NAN), 1.0);
    }
}
