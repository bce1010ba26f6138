//! The canvas furniture: scale bar, north arrow, cursor coordinates with the layer
//! values under the cursor, and the legends of the layers shown.

use super::super::display::Layer;
use super::super::{Studio, style};
use super::nice_length;
use super::overlays::{arrow, viridis32};
use egui::{Align2, FontId, Pos2, Rect, Stroke, pos2, vec2};

/// Scale bar, north arrow, cursor coordinates, legends.
pub(super) fn draw_furniture(
    studio: &mut Studio,
    painter: &egui::Painter,
    rect: Rect,
    hover: Option<Pos2>,
) {
    let mpp = studio.view.metres_per_point;
    let length = nice_length(mpp * 120.0);
    let px = (length / mpp) as f32;
    let base = rect.left_bottom() + vec2(16.0, -18.0);
    painter.rect_filled(
        Rect::from_min_size(base + vec2(-6.0, -22.0), vec2(px + 70.0, 30.0)),
        4.0,
        style::CANVAS_PLATE,
    );
    painter.line_segment(
        [base, base + vec2(px, 0.0)],
        Stroke::new(3.0, style::CANVAS_TEXT),
    );
    for x in [0.0, px] {
        painter.line_segment(
            [base + vec2(x, -6.0), base + vec2(x, 2.0)],
            Stroke::new(2.0, style::CANVAS_TEXT),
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
        style::CANVAS_TEXT,
    );
    // North up.
    let n = rect.right_top() + vec2(-28.0, 30.0);
    arrow(
        painter,
        n + vec2(0.0, 10.0),
        std::f64::consts::FRAC_PI_2,
        20.0,
        Stroke::new(2.0, style::CANVAS_TEXT),
    );
    painter.text(
        n + vec2(0.0, 14.0),
        Align2::CENTER_TOP,
        "N",
        FontId::proportional(12.0),
        style::CANVAS_TEXT,
    );

    if let Some(h) = hover {
        let w = studio.view.world_from_screen(rect, h);
        let level = studio.level;
        let (values, relief_mm) = match studio.shown_map().levels.get(level) {
            Some(l) => (l.sample(w[0], w[1]), l.relief_mm(w[0], w[1])),
            None => (None, None),
        };
        let mut text = format!("x {:.2} m   y {:.2} m", w[0], w[1]);
        if let Some([e, n]) = studio.mine_plan.in_grid(w) {
            text.push_str(&format!("   E {e:.2}  N {n:.2}"));
        }
        if let Some((m, v, wt)) = values {
            text.push_str(&format!("   M {m}  V {}  W {wt}", v as u8));
        }
        if let Some(z) = relief_mm {
            text.push_str(&format!("   relief {z:+.1} mm"));
        }
        let pos = rect.right_bottom() + vec2(-12.0, -12.0);
        let galley_rect = painter.text(
            pos,
            Align2::RIGHT_BOTTOM,
            &text,
            FontId::monospace(12.0),
            style::CANVAS_TEXT,
        );
        painter.rect_filled(galley_rect.expand(4.0), 3.0, style::CANVAS_PLATE);
        painter.text(
            pos,
            Align2::RIGHT_BOTTOM,
            text,
            FontId::monospace(12.0),
            style::CANVAS_TEXT,
        );
    }

    // Legends, below the north arrow: the validity key, the weight colour scale, the
    // node probability scale.
    let mut y = rect.top() + 96.0;
    if studio.layers.style(Layer::Validity).visible {
        let keys = [
            (style::VALID, "valid"),
            (style::INVALID, "seen, no agreed value"),
            (egui::Color32::TRANSPARENT, "not mapped"),
        ];
        y += swatches(
            painter,
            pos2(rect.right() - 12.0, y - 18.0),
            "validity",
            &keys,
        ) + 12.0;
    }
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
    let relief_shown = studio.layers.relief.visible
        && studio
            .map
            .levels
            .get(studio.level)
            .is_some_and(|l| l.relief.is_some());
    if relief_shown {
        let range = studio.layers.relief_range_mm;
        diverging_bar(
            painter,
            pos2(rect.right() - 40.0, y),
            &format!("-{range:.0} mm"),
            &format!("+{range:.0} mm"),
            "relief",
        );
        y += 170.0;
    }
    if studio.overlays.graph && studio.rssi.is_some() {
        colour_bar(painter, pos2(rect.right() - 40.0, y), "0", "max", "P(node)");
        painter.circle_filled(pos2(rect.right() - 30.0, y + 150.0), 4.0, style::EXCLUDED);
        painter.text(
            pos2(rect.right() - 36.0, y + 150.0),
            Align2::RIGHT_CENTER,
            "excluded",
            FontId::proportional(11.0),
            style::CANVAS_TEXT,
        );
    }
    if studio.map.levels.is_empty() && studio.building.is_none() {
        let text = if studio.survey.is_none() {
            "Open a survey (File > Open survey…) or drop its folder, or a ROS 2 bag, here"
        } else {
            "Building the mosaic…"
        };
        painter.text(
            rect.center(),
            Align2::CENTER_CENTER,
            text,
            FontId::proportional(18.0),
            style::FURNITURE_LIGHT,
        );
    }
}

/// A key of colour swatches and their meanings, right-aligned at `top_right`; its
/// height.
fn swatches(
    painter: &egui::Painter,
    top_right: Pos2,
    title: &str,
    keys: &[(egui::Color32, &str)],
) -> f32 {
    let (row, width) = (16.0, 170.0);
    let height = 22.0 + row * keys.len() as f32;
    let plate = Rect::from_min_size(top_right + vec2(-width, 0.0), vec2(width, height));
    painter.rect_filled(plate, 4.0, style::CANVAS_PLATE);
    painter.text(
        plate.left_top() + vec2(8.0, 4.0),
        Align2::LEFT_TOP,
        title,
        FontId::proportional(11.0),
        style::CANVAS_TEXT,
    );
    for (k, (colour, label)) in keys.iter().enumerate() {
        let y = plate.top() + 20.0 + row * k as f32;
        let swatch = Rect::from_min_size(pos2(plate.left() + 8.0, y + 2.0), vec2(12.0, 10.0));
        painter.rect_filled(swatch, 1.0, *colour);
        painter.rect_stroke(
            swatch,
            1.0,
            Stroke::new(1.0, style::FURNITURE_LIGHT),
            egui::StrokeKind::Inside,
        );
        painter.text(
            pos2(swatch.right() + 6.0, y),
            Align2::LEFT_TOP,
            *label,
            FontId::proportional(11.0),
            style::CANVAS_TEXT,
        );
    }
    height
}

fn colour_bar(painter: &egui::Painter, top: Pos2, low: &str, high: &str, title: &str) {
    bar_of(painter, top, low, high, title, &|t| viridis32(t as f64));
}

/// A colour bar of the diverging map (blue below 0, white, red above).
fn diverging_bar(painter: &egui::Painter, top: Pos2, low: &str, high: &str, title: &str) {
    bar_of(painter, top, low, high, title, &|t| {
        let [r, g, b] = timtam_core::colormap::diverging(2.0 * t as f64 - 1.0);
        egui::Color32::from_rgb(r, g, b)
    });
}

/// A vertical colour bar of `colour(t)`, `t` from 0 (bottom, `low`) to 1 (top, `high`).
fn bar_of(
    painter: &egui::Painter,
    top: Pos2,
    low: &str,
    high: &str,
    title: &str,
    colour: &dyn Fn(f32) -> egui::Color32,
) {
    let h = 120.0;
    let w = 14.0;
    painter.rect_filled(
        Rect::from_min_size(top + vec2(-70.0, -18.0), vec2(100.0, h + 36.0)),
        4.0,
        style::CANVAS_PLATE,
    );
    let steps = 24;
    for k in 0..steps {
        let t0 = k as f32 / steps as f32;
        let r = Rect::from_min_size(
            top + vec2(0.0, h * (1.0 - t0) - h / steps as f32),
            vec2(w, h / steps as f32 + 0.5),
        );
        painter.rect_filled(r, 0.0, colour(t0 + 0.5 / steps as f32));
    }
    painter.text(
        top + vec2(-6.0, 0.0),
        Align2::RIGHT_TOP,
        high,
        FontId::proportional(11.0),
        style::CANVAS_TEXT,
    );
    painter.text(
        top + vec2(-6.0, h),
        Align2::RIGHT_BOTTOM,
        low,
        FontId::proportional(11.0),
        style::CANVAS_TEXT,
    );
    painter.text(
        top + vec2(w / 2.0, -4.0),
        Align2::CENTER_BOTTOM,
        title,
        FontId::proportional(11.0),
        style::CANVAS_TEXT,
    );
}
