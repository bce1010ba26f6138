//! PNG plots for evaluations: error CDFs, confidence against error, and worst cases
//! (a query beside the mosaic under its best fit). Drawn on the [`crate::raster`] canvas.

use crate::raster::{BLACK, Canvas, Rgb, WHITE};
use std::path::Path;

pub const BLUE: Rgb = [31, 119, 180];
pub const ORANGE: Rgb = [255, 127, 14];
pub const GREEN: Rgb = [44, 160, 44];
pub const RED: Rgb = [214, 39, 40];
const GREY: Rgb = [200, 200, 200];

/// A plot area with a log-scaled x axis (metres; or linear from `x_min` to `x_max`
/// where `linear_x`) and a linear y axis.
struct Axes {
    linear_x: bool,
    /// Ticks of a linear x axis (empty: the y axis's).
    x_ticks: Vec<f64>,
    left: i64,
    top: i64,
    width: i64,
    height: i64,
    x_min: f64,
    x_max: f64,
    y_min: f64,
    y_max: f64,
}

impl Axes {
    fn px(&self, x: f64, y: f64) -> (i64, i64) {
        let lx = if self.linear_x {
            (x - self.x_min) / (self.x_max - self.x_min)
        } else {
            (x.max(self.x_min).log10() - self.x_min.log10())
                / (self.x_max.log10() - self.x_min.log10())
        };
        let ly = (y - self.y_min) / (self.y_max - self.y_min);
        (
            self.left + (lx.clamp(0.0, 1.0) * self.width as f64) as i64,
            self.top + self.height - (ly.clamp(0.0, 1.0) * self.height as f64) as i64,
        )
    }

    fn draw(&self, c: &mut Canvas, x_label: &str, y_label: &str, y_ticks: &[f64]) {
        let mut decade = self.x_min;
        while !self.linear_x && decade <= self.x_max * 1.0001 {
            let (x, _) = self.px(decade, self.y_min);
            c.line(x, self.top, x, self.top + self.height, GREY);
            let label = if decade < 0.01 {
                format!("{:.0} MM", decade * 1000.0)
            } else if decade < 1.0 {
                format!("{:.0} CM", decade * 100.0)
            } else {
                format!("{decade:.0} M")
            };
            let w = Canvas::text_width(&label, 2);
            c.text(x - w / 2, self.top + self.height + 8, &label, 2, BLACK);
            decade *= 10.0;
        }
        if self.linear_x {
            let x_ticks = if self.x_ticks.is_empty() {
                y_ticks
            } else {
                &self.x_ticks
            };
            for &t in x_ticks {
                let (x, _) = self.px(t, self.y_min);
                c.line(x, self.top, x, self.top + self.height, GREY);
                let label = format!("{t:.1}");
                let w = Canvas::text_width(&label, 2);
                c.text(x - w / 2, self.top + self.height + 8, &label, 2, BLACK);
            }
        }
        for &t in y_ticks {
            let (_, y) = self.px(self.x_min, t);
            c.line(self.left, y, self.left + self.width, y, GREY);
            let label = format!("{t:.1}");
            c.text(
                self.left - Canvas::text_width(&label, 2) - 6,
                y - 7,
                &label,
                2,
                BLACK,
            );
        }
        c.rect_outline(self.left, self.top, self.width + 1, self.height + 1, BLACK);
        let w = Canvas::text_width(x_label, 2);
        c.text(
            self.left + self.width / 2 - w / 2,
            self.top + self.height + 32,
            x_label,
            2,
            BLACK,
        );
        c.text_vertical(
            12,
            self.top + self.height / 2 + Canvas::text_width(y_label, 2) / 2,
            y_label,
            2,
            BLACK,
        );
    }
}

fn canvas_with_title(title: &str) -> (Canvas, Axes) {
    let mut c = Canvas::new(900, 620, WHITE);
    c.text(90, 16, title, 3, BLACK);
    let axes = Axes {
        linear_x: false,
        x_ticks: Vec::new(),
        left: 90,
        top: 70,
        width: 770,
        height: 460,
        x_min: 0.001,
        x_max: 10.0,
        y_min: 0.0,
        y_max: 1.0,
    };
    (c, axes)
}

fn legend(c: &mut Canvas, entries: &[(&str, Rgb)], x: i64, y: i64) {
    for (i, (label, colour)) in entries.iter().enumerate() {
        let yy = y + i as i64 * 26;
        c.fill_rect(x, yy, 22, 14, *colour);
        c.text(x + 30, yy, label, 2, BLACK);
    }
}

/// Empirical CDFs of position errors (metres), one curve per series.
pub fn error_cdf(
    path: &Path,
    title: &str,
    series: &[(&str, &[f64], Rgb)],
) -> crate::error::Result<()> {
    let (mut c, axes) = canvas_with_title(title);
    axes.draw(
        &mut c,
        "POSITION ERROR",
        "FRACTION OF QUERIES",
        &[0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
    );
    for (_, values, colour) in series {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1) as f64;
        let mut last = axes.px(axes.x_min, 0.0);
        for (i, e) in v.iter().enumerate() {
            let (x, y0) = axes.px(*e, i as f64 / n);
            let (_, y1) = axes.px(*e, (i + 1) as f64 / n);
            for d in -1..=1 {
                c.line(last.0, last.1 + d, x, y0 + d, *colour);
                c.line(x + d, y0, x + d, y1, *colour);
            }
            last = (x, y1);
        }
        for d in -1..=1 {
            c.line(
                last.0,
                last.1 + d,
                axes.left + axes.width,
                last.1 + d,
                *colour,
            );
        }
    }
    let entries: Vec<(&str, Rgb)> = series.iter().map(|(l, _, c)| (*l, *c)).collect();
    legend(&mut c, &entries, axes.left + 20, axes.top + 20);
    c.save_png(path)
}

/// Confidence against the best fit's error, with the threshold and the 10 cm success
/// line; applied refinements in green, the others in red.
pub fn confidence_vs_error(
    path: &Path,
    title: &str,
    points: &[(f64, f64, bool)],
    threshold: f64,
    success_m: f64,
) -> crate::error::Result<()> {
    let (mut c, mut axes) = canvas_with_title(title);
    axes.y_max = points.iter().map(|p| p.1).fold(1.0f64, f64::max).min(2.0);
    axes.draw(
        &mut c,
        "ERROR OF THE BEST FIT",
        "CONFIDENCE",
        &[0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
    );
    let (x0, y) = axes.px(axes.x_min, threshold);
    for xx in (x0..axes.left + axes.width).step_by(12) {
        c.line(xx, y, (xx + 6).min(axes.left + axes.width), y, ORANGE);
    }
    c.text(
        axes.left + axes.width - 210,
        y - 20,
        &format!("THRESHOLD {threshold:.2}"),
        2,
        ORANGE,
    );
    let (xs, _) = axes.px(success_m, 0.0);
    for yy in (axes.top..axes.top + axes.height).step_by(12) {
        c.line(xs, yy, xs, (yy + 6).min(axes.top + axes.height), BLUE);
    }
    for &(err, conf, applied) in points {
        let (x, y) = axes.px(err, conf);
        c.dot(x, y, 3, if applied { GREEN } else { RED });
    }
    legend(
        &mut c,
        &[("APPLIED", GREEN), ("NOT APPLIED", RED), ("10 CM", BLUE)],
        axes.left + 20,
        axes.top + 20,
    );
    c.save_png(path)
}

/// A reliability diagram: each bin's observed success rate against its mean
/// confidence, dot size by the number of queries, with the diagonal a calibrated
/// confidence lies on.
pub fn reliability(
    path: &Path,
    title: &str,
    bins: &[crate::evaluate::ReliabilityBin],
) -> crate::error::Result<()> {
    let (mut c, mut axes) = canvas_with_title(title);
    axes.linear_x = true;
    axes.x_min = 0.0;
    axes.x_max = 1.0;
    let ticks = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0];
    axes.draw(&mut c, "CONFIDENCE", "OBSERVED SUCCESS (< 10 CM)", &ticks);
    let (x0, y0) = axes.px(0.0, 0.0);
    let (x1, y1) = axes.px(1.0, 1.0);
    let steps = 60;
    for k in (0..steps).step_by(2) {
        let at = |k: i64| (x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps);
        let (a, b) = (at(k), at(k + 1));
        c.line(a.0, a.1, b.0, b.1, BLUE);
    }
    let most = bins.iter().map(|b| b.queries).max().unwrap_or(1).max(1) as f64;
    let mut last: Option<(i64, i64)> = None;
    for b in bins {
        let (x, y) = axes.px(b.predicted, b.observed);
        if let Some((lx, ly)) = last {
            for d in -1..=1 {
                c.line(lx, ly + d, x, y + d, GREEN);
            }
        }
        last = Some((x, y));
    }
    for b in bins {
        let (x, y) = axes.px(b.predicted, b.observed);
        let radius = 3 + (9.0 * (b.queries as f64 / most).sqrt()) as i64;
        c.dot(x, y, radius, GREEN);
        let label = format!("{}", b.queries);
        let w = Canvas::text_width(&label, 2);
        let lx = if x + radius + 4 + w > axes.left + axes.width {
            x - radius - 4 - w
        } else {
            x + radius + 4
        };
        c.text(lx, y - 7, &label, 2, BLACK);
    }
    legend(
        &mut c,
        &[("BINS (QUERIES)", GREEN), ("CALIBRATED", BLUE)],
        axes.left + 20,
        axes.top + 20,
    );
    c.save_png(path)
}

/// Round tick values from `lo` to `hi`, about `count` of them.
fn ticks(lo: f64, hi: f64, count: usize) -> Vec<f64> {
    let raw = (hi - lo).abs().max(1e-9) / count.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 4 * count + 2 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

/// A signed offset (metres) against the distance along a route (metres), one series of
/// points per level, with `half_width_m` dashed either side of zero.
pub fn offset_along_route(
    path: &Path,
    title: &str,
    series: &[(String, Vec<[f64; 2]>)],
    half_width_m: f64,
) -> crate::error::Result<()> {
    let (mut c, mut axes) = canvas_with_title(title);
    let along = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p[0]))
        .fold(1.0f64, f64::max);
    let largest = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p[1].abs()))
        .fold(half_width_m * 1.3, f64::max)
        .max(0.01);
    axes.linear_x = true;
    axes.x_min = 0.0;
    axes.x_max = along;
    axes.y_min = -largest;
    axes.y_max = largest;
    axes.x_ticks = ticks(0.0, along, 8);
    axes.draw(
        &mut c,
        "ALONG THE ROUTE (M)",
        "OFFSET, LEFT + (M)",
        &ticks(-largest, largest, 6),
    );
    let (x0, _) = axes.px(0.0, 0.0);
    let (x1, _) = axes.px(along, 0.0);
    for w in [-half_width_m, half_width_m] {
        let (_, y) = axes.px(0.0, w);
        for xx in (x0..x1).step_by(12) {
            c.line(xx, y, (xx + 6).min(x1), y, RED);
        }
    }
    let (_, y_zero) = axes.px(0.0, 0.0);
    c.line(x0, y_zero, x1, y_zero, BLACK);
    let colours = [BLUE, GREEN, ORANGE, [148, 103, 189], [140, 86, 75]];
    let mut entries: Vec<(String, Rgb)> = Vec::new();
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = colours[i % colours.len()];
        let mut last: Option<(i64, i64, f64)> = None;
        for p in points {
            let (x, y) = axes.px(p[0], p[1]);
            // Joined where the route runs on; a jump along it (another run) breaks it.
            if let Some((lx, ly, la)) = last
                && p[0] >= la
                && p[0] - la < 5.0
            {
                c.line(lx, ly, x, y, colour);
            }
            c.dot(x, y, 2, colour);
            last = Some((x, y, p[0]));
        }
        entries.push((name.to_uppercase(), colour));
    }
    entries.push(("GALLERY HALF-WIDTH".into(), RED));
    let refs: Vec<(&str, Rgb)> = entries.iter().map(|(n, c)| (n.as_str(), *c)).collect();
    legend(&mut c, &refs, axes.left + 20, axes.top + 20);
    c.save_png(path)
}

/// One worst case: a label and two grey patches of equal size (query, mosaic).
pub struct WorstCase {
    pub label: String,
    pub width: u32,
    pub height: u32,
    pub query: Vec<u8>,
    pub mosaic: Vec<u8>,
}

/// The worst cases stacked, each query beside the mosaic under its best fit.
pub fn worst_cases(path: &Path, cases: &[WorstCase]) -> crate::error::Result<()> {
    let scale = 2u32;
    let w = cases.iter().map(|c| c.width / scale).max().unwrap_or(1);
    let row_h = cases.iter().map(|c| c.height / scale).max().unwrap_or(1) + 40;
    let label_w = cases
        .iter()
        .map(|c| Canvas::text_width(&c.label, 2))
        .max()
        .unwrap_or(0) as u32
        + 20;
    let row_h = row_h + 22;
    let mut canvas = Canvas::new(
        (2 * w + 30).max(label_w).max(400),
        row_h * cases.len().max(1) as u32 + 10,
        WHITE,
    );
    for (i, case) in cases.iter().enumerate() {
        let top = (i as u32 * row_h) as i64 + 8;
        canvas.text(10, top, &case.label, 2, BLACK);
        canvas.text(10, top + 22, "QUERY", 1, BLACK);
        canvas.text(
            20 + w as i64,
            top + 22,
            "MOSAIC UNDER THE BEST FIT",
            1,
            BLACK,
        );
        let top = top + 12;
        for (k, pixels) in [&case.query, &case.mosaic].iter().enumerate() {
            let left = 10 + k as i64 * (w as i64 + 10);
            for y in 0..case.height / scale {
                for x in 0..case.width / scale {
                    let v = pixels[(y * scale * case.width + x * scale) as usize];
                    canvas.set(left + x as i64, top + 24 + y as i64, [v, v, v]);
                }
            }
        }
    }
    canvas.save_png(path)
}
