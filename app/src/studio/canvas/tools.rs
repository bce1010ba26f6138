//! The canvas tools: what a click or a drag does in Select, Anchor, Initial pose,
//! Measure and Mask, and the picking, placing and moving they need.

use super::super::project::EditKind;
use super::super::{Selection, Studio};
use super::{CanvasView, DragKind, DragState, Tool};
use egui::{Pos2, Rect};
use timtam_core::Pose2;
use timtam_core::survey::{Anchor, AnchorPose, Role};

const PICK_RADIUS_PT: f32 = 10.0;

pub(super) fn heading_of(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

impl Studio {
    /// The name of the level the canvas shows.
    pub fn level_name(&self) -> Option<String> {
        self.shown_levels()
            .get(self.level)
            .and_then(|l| l.level.clone())
    }

    /// The levels of the map the canvas draws: the growing one while a build runs.
    pub fn shown_levels(&self) -> &[super::super::display::DisplayLevel] {
        match &self.building {
            Some(b) if self.building_shown() => &b.levels,
            _ => &self.map.levels,
        }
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
                let p = Pose2::new(p[0], p[1], 0.0);
                a.1.distance(&p).total_cmp(&b.1.distance(&p))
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
        let Some((frame_id, level)) = self
            .survey
            .as_ref()
            .and_then(|s| s.frames.get(frame))
            .map(|f| (f.frame_id.clone(), f.level.clone()))
        else {
            return;
        };
        if let Err(refusal) = self.check_same_level(&format!("frame {frame_id}"), &level) {
            self.notify_error(refusal);
            return;
        }
        let anchor = Anchor {
            sigma: None,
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
        if let Some(run) = self.map_runs.placing_start {
            self.place_run_start(run, p, theta);
            return;
        }
        let Some((frame_id, level)) = self
            .initial_pose_frame
            .and_then(|i| self.survey.as_ref()?.frames.get(i))
            .map(|f| (f.frame_id.clone(), f.level.clone()))
        else {
            self.notify_error("choose a query frame for the initial pose".into());
            return;
        };
        if let Err(refusal) = self.check_same_level(&format!("query {frame_id}"), &level) {
            self.notify_error(refusal);
            return;
        }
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
                        q.refined.translation(),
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

pub(super) fn tool_input(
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
            Tool::InitialPose if studio.map_runs.placing_start.is_some() => {
                studio.set_initial_pose(p, 0.0);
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
            Tool::Mask => studio.mask_click(p, rect),
        }
    }
    if studio.tool == Tool::Mask {
        studio.mask_keys(&response.ctx);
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
            Tool::Mask => match (studio.corner_at(rect, start_screen), studio.mask_at(start)) {
                (Some((m, k)), _) => DragKind::MoveCorner(m, k),
                (None, Some(m)) => DragKind::MoveMask(m),
                (None, None) => DragKind::Pan,
            },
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
            DragKind::MoveCorner(m, k) => studio.move_corner(m, k, b),
            DragKind::MoveMask(m) => studio.move_mask(m, [b[0] - a[0], b[1] - a[1]]),
        }
    }
}
