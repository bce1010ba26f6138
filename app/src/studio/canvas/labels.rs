//! Map labels that do not pile up: each label takes the first corner around its point
//! (up-right, up-left, down-right, down-left) that overlaps no label already placed,
//! and is left out where none is free (the item's symbol is still drawn).

use egui::{Pos2, Rect, Vec2, pos2, vec2};

/// The gap between a point and its label.
const GAP: f32 = 8.0;

/// Labels placed so far in one painted frame.
#[derive(Default)]
pub struct LabelPlacer {
    placed: Vec<Rect>,
}

impl LabelPlacer {
    /// Where a label of `size` goes beside `at`, or `None` where every corner would
    /// overlap a label already placed.
    pub fn place(&mut self, at: Pos2, size: Vec2) -> Option<Rect> {
        let corners = [
            pos2(at.x + GAP, at.y - GAP - size.y),
            pos2(at.x - GAP - size.x, at.y - GAP - size.y),
            pos2(at.x + GAP, at.y + GAP),
            pos2(at.x - GAP - size.x, at.y + GAP),
        ];
        let free = corners
            .into_iter()
            .map(|min| Rect::from_min_size(min, size))
            .find(|r| !self.placed.iter().any(|p| p.expand(1.0).intersects(*r)))?;
        self.placed.push(free);
        Some(free)
    }

    /// Draws `text` beside `at` where there is room; whether it was drawn.
    pub fn text(
        &mut self,
        painter: &egui::Painter,
        at: Pos2,
        text: &str,
        font: egui::FontId,
        colour: egui::Color32,
    ) -> bool {
        let galley = painter.layout_no_wrap(text.to_owned(), font, colour);
        match self.place(at, galley.size() + vec2(0.0, 0.0)) {
            Some(r) => {
                painter.galley(r.min, galley, colour);
                true
            }
            None => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_at_one_point_take_the_four_corners_then_are_left_out() {
        let mut placer = LabelPlacer::default();
        let at = pos2(100.0, 100.0);
        let size = vec2(60.0, 12.0);
        let rects: Vec<Option<Rect>> = (0..5).map(|_| placer.place(at, size)).collect();
        assert!(rects[..4].iter().all(Option::is_some));
        assert!(rects[4].is_none(), "a fifth label has no free corner");
        // No two placed labels overlap, and each is beside the point.
        for (i, a) in rects[..4].iter().flatten().enumerate() {
            assert!(!a.contains(at));
            for b in rects[..4].iter().flatten().skip(i + 1) {
                assert!(!a.intersects(*b), "{a:?} and {b:?}");
            }
        }
        // Far away there is room again.
        assert!(placer.place(pos2(400.0, 400.0), size).is_some());
    }
}
