//! Mask polygons on the canvas: the Mask tool's clicks (a corner per click, snapped to
//! the mosaic's pixel corners; a click on the first corner closes the polygon; Esc
//! drops it), moving a corner or a whole mask by dragging it, and drawing every mask
//! of the shown
//! level (`no_map` red, `no_match` amber) with the polygon being drawn or dragged.

use super::super::project::EditKind;
use super::super::{Studio, style};
use egui::{Color32, Pos2, Rect, Shape, Stroke};
use timtam_core::survey::{Mask, MaskKind};

const CORNER_PICK_PT: f32 = 9.0;

/// The colour a mask of `kind` is drawn in.
pub fn mask_colour(kind: MaskKind) -> Color32 {
    match kind {
        MaskKind::NoMap => style::MASK_NO_MAP,
        MaskKind::NoMatch => style::MASK_NO_MATCH,
    }
}

impl Studio {
    /// The masks the project uses now (its edits, else the survey's).
    pub fn masks(&self) -> Vec<Mask> {
        match (&self.project.editable.masks, &self.survey) {
            (Some(m), _) => m.clone(),
            (None, Some(s)) => s.masks.clone(),
            (None, None) => Vec::new(),
        }
    }

    /// A world point snapped to the nearest corner of the mosaic's pixels.
    fn snap(&self, p: [f64; 2]) -> [f64; 2] {
        let r = self.project.editable.params.mosaic.resolution_m;
        // Divided by a whole number of pixels per metre where there is one, so that a
        // corner is the decimal it looks like (22.74, not 22.740000000000002).
        let per_m = (1.0 / r).round();
        let snap = |v: f64| {
            let n = (v / r).round();
            if ((1.0 / r) - per_m).abs() < 1e-9 {
                n / per_m
            } else {
                n * r
            }
        };
        [snap(p[0]), snap(p[1])]
    }

    /// A click of the Mask tool: a corner, or the polygon closed on its first corner.
    pub(super) fn mask_click(&mut self, p: [f64; 2], rect: Rect) {
        let closes = self.drawing.len() >= 3
            && self.drawing.first().is_some_and(|&first| {
                let s = self.view.screen_from_world(rect, first);
                s.distance(self.view.screen_from_world(rect, p)) <= CORNER_PICK_PT
            });
        if closes {
            self.close_mask();
            return;
        }
        let corner = self.snap(p);
        if self.drawing.last() != Some(&corner) {
            self.drawing.push(corner);
        }
    }

    /// The polygon being drawn becomes a mask of the shown level, as an undoable edit
    /// (refused, with a message, where it would cross itself).
    pub fn close_mask(&mut self) {
        if self.drawing.len() < 3 {
            return;
        }
        let mut ring = std::mem::take(&mut self.drawing);
        ring.push(ring[0]);
        let mask = Mask {
            kind: self.mask_kind,
            level: self.level_name(),
            rings: vec![ring],
        };
        if let Err(why) = timtam_core::survey::curation::check_mask(&mask) {
            self.notify_error(format!("the mask was not added: {why}"));
            return;
        }
        let mut masks = self.masks();
        masks.push(mask);
        let label = format!("Add {} mask", self.mask_kind.as_str());
        self.edit(EditKind::Curation, &label, |e| e.masks = Some(masks));
    }

    /// Esc drops the polygon being drawn; Enter closes it.
    pub(super) fn mask_keys(&mut self, ctx: &egui::Context) {
        let (escape, enter) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::Escape),
                i.key_pressed(egui::Key::Enter),
            )
        });
        if escape {
            self.drawing.clear();
        }
        if enter {
            self.close_mask();
        }
    }

    /// The corner of a mask on the shown level under a screen point.
    pub(super) fn corner_at(&self, rect: Rect, screen: Pos2) -> Option<(usize, usize)> {
        let level = self.level_name();
        let mut best: Option<(f32, (usize, usize))> = None;
        for (m, mask) in self.masks().iter().enumerate() {
            if !mask.on_level(level.as_deref()) {
                continue;
            }
            let Some(ring) = mask.rings.first() else {
                continue;
            };
            for (k, &corner) in ring.iter().enumerate().take(ring.len().saturating_sub(1)) {
                let d = self.view.screen_from_world(rect, corner).distance(screen);
                if d <= CORNER_PICK_PT && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, (m, k)));
                }
            }
        }
        best.map(|(_, at)| at)
    }

    /// Moves corner `k` of mask `m` to `p` (snapped), as one undoable edit; refused
    /// with a message where the polygon would cross itself.
    pub(super) fn move_corner(&mut self, m: usize, k: usize, p: [f64; 2]) {
        let corner = self.snap(p);
        let mut masks = self.masks();
        let Some(ring) = masks.get_mut(m).and_then(|mask| mask.rings.first_mut()) else {
            return;
        };
        let last = ring.len() - 1;
        if k >= last {
            return;
        }
        ring[k] = corner;
        if k == 0 {
            ring[last] = corner;
        }
        if let Err(why) = timtam_core::survey::curation::check_mask(&masks[m]) {
            self.notify_error(format!("the corner was not moved: {why}"));
            return;
        }
        self.edit(EditKind::Curation, "Move mask corner", |e| {
            e.masks = Some(masks)
        });
    }

    /// The mask of the shown level a world point is inside (the last drawn on top).
    pub(super) fn mask_at(&self, p: [f64; 2]) -> Option<usize> {
        let level = self.level_name();
        self.masks()
            .iter()
            .enumerate()
            .rev()
            .find(|(_, m)| m.on_level(level.as_deref()) && m.contains(p))
            .map(|(i, _)| i)
    }

    /// Moves mask `m` by `delta` (snapped to whole pixels), as one undoable edit.
    pub(super) fn move_mask(&mut self, m: usize, delta: [f64; 2]) {
        let d = self.snap(delta);
        let mut masks = self.masks();
        let Some(mask) = masks.get_mut(m) else {
            return;
        };
        if d == [0.0, 0.0] {
            return;
        }
        for ring in &mut mask.rings {
            for corner in ring.iter_mut() {
                *corner = self.snap([corner[0] + d[0], corner[1] + d[1]]);
            }
        }
        self.edit(EditKind::Curation, "Move mask", |e| e.masks = Some(masks));
    }

    /// Deletes mask `m`, as an undoable edit.
    pub fn delete_mask(&mut self, m: usize) {
        let mut masks = self.masks();
        if m < masks.len() {
            masks.remove(m);
            self.edit(EditKind::Curation, "Delete mask", |e| e.masks = Some(masks));
        }
    }
}

/// Every mask of the shown level, and the polygon being drawn.
pub(super) fn draw_masks(studio: &Studio, painter: &egui::Painter, rect: Rect) {
    let level = studio.level_name();
    let to = |p: [f64; 2]| studio.view.screen_from_world(rect, p);
    let editing = studio.tool == super::Tool::Mask;
    for mask in studio
        .masks()
        .iter()
        .filter(|m| m.on_level(level.as_deref()))
    {
        let colour = mask_colour(mask.kind);
        for (r, ring) in mask.rings.iter().enumerate() {
            let points: Vec<Pos2> = ring.iter().map(|&p| to(p)).collect();
            let fill = if r == 0 {
                colour.gamma_multiply(0.25)
            } else {
                Color32::TRANSPARENT
            };
            // Outline and a light fill (egui fills convex shapes only, so the fill is a
            // fan of the outer ring's triangles from its centre of mass where convex).
            if r == 0 && is_convex(&points) {
                painter.add(Shape::convex_polygon(points.clone(), fill, Stroke::NONE));
            }
            painter.add(Shape::line(points.clone(), Stroke::new(2.0, colour)));
            if editing && r == 0 {
                for p in points.iter().take(points.len().saturating_sub(1)) {
                    painter.rect_filled(
                        Rect::from_center_size(*p, egui::vec2(7.0, 7.0)),
                        1.0,
                        colour,
                    );
                }
            }
        }
    }
    if !studio.drawing.is_empty() {
        let colour = mask_colour(studio.mask_kind);
        let points: Vec<Pos2> = studio.drawing.iter().map(|&p| to(p)).collect();
        painter.add(Shape::dashed_line(
            &points,
            Stroke::new(2.0, colour),
            6.0,
            4.0,
        ));
        for p in &points {
            painter.circle_filled(*p, 4.0, colour);
        }
    }
}

fn is_convex(points: &[Pos2]) -> bool {
    let n = points.len().saturating_sub(1);
    if n < 3 {
        return false;
    }
    let mut sign = 0.0f32;
    for i in 0..n {
        let (a, b, c) = (points[i], points[(i + 1) % n], points[(i + 2) % n]);
        let cross = (b - a).x * (c - b).y - (b - a).y * (c - b).x;
        if cross.abs() > 1e-3 {
            if sign != 0.0 && cross.signum() != sign {
                return false;
            }
            sign = cross.signum();
        }
    }
    true
}
