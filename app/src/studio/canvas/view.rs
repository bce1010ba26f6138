//! World ↔ screen for the canvas: north up, metres, a centre and a scale; zoom around
//! a point, fit a box; round scale-bar lengths.

use egui::{Pos2, Rect, pos2};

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

#[cfg(test)]
mod tests {
    use super::*;
    use egui::vec2;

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
