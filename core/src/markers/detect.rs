//! AprilTag 36h11 detection in a raw (distorted) frame: an adaptive threshold, dark
//! connected components of a tag's size, a quadrilateral from each one's convex hull,
//! its four edges located to a fraction of a pixel along their normals and fitted as
//! straight lines on the ceiling plane (where the tag is a square, whatever the lens),
//! and the 6 x 6 code cells sampled through the camera model and decoded.
//!
//! Corners come back in the tag's own order (top-left, top-right, bottom-right,
//! bottom-left of the family's reference image), in raw pixels and on the ceiling plane
//! in the camera's (forward, left) axes.

use super::components::{Small, components};
use super::tag36h11::{BIT_X, BIT_Y, CODES};
use crate::camera::Camera;
use crate::imageio::GrayImage;

/// What the detector looks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorSettings {
    /// The smallest and largest side of a tag's black square in the image, pixels.
    pub side_px: (f64, f64),
    /// Least grey-level difference between a tag's white and black cells.
    pub min_contrast: f64,
    /// Most code bits that may be wrong (the family corrects up to 5; 2 keeps false ids
    /// out on rock).
    pub max_hamming: u32,
    /// Only dark components that enclose a light region (a tag's black ring encloses
    /// its white cells; five in six of rock's components enclose none): about half the
    /// work on rock, but about one tag in a hundred is missed, where its ring breaks up
    /// (small, at the image's edge). A survey's first pass sets it: each tag is then
    /// found where it is seen nearer the centre.
    pub enclosing_only: bool,
}

impl DetectorSettings {
    /// Settings for tags of edge `size_m` (the smallest and largest surveyed) seen by
    /// `camera`: the side in pixels at the image centre, with room for the lens
    /// shrinking it towards the edges and the ceiling's distance varying.
    pub fn for_camera(camera: &Camera, size_m: (f64, f64)) -> DetectorSettings {
        let k = &camera.intrinsics;
        let px_per_m = k.fx.min(k.fy) / camera.ceiling_distance_m;
        DetectorSettings {
            side_px: (size_m.0 * px_per_m * 0.4, size_m.1 * px_per_m * 1.5),
            min_contrast: 20.0,
            max_hamming: 2,
            enclosing_only: false,
        }
    }
}

/// One tag found in a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub id: u32,
    /// Corners in raw pixels (OpenCV's convention: a pixel's centre at integer
    /// coordinates), in the tag's order: top-left, top-right, bottom-right, bottom-left.
    pub corners_px: [[f64; 2]; 4],
    /// The same corners on the ceiling plane, in the camera's (forward, left) axes,
    /// metres, at the camera's nominal ceiling distance.
    pub corners_in_camera: [[f64; 2]; 4],
    /// Code bits that did not match.
    pub hamming: u32,
    /// Grey levels between the white and the black cells.
    pub contrast: f64,
    /// RMS distance of the located edge points from their fitted lines on the ceiling
    /// plane, metres.
    pub edge_rms_m: f64,
}

/// Finds every tag36h11 tag seen whole in `image`, a raw frame of `camera`.
pub fn detect(image: &GrayImage, camera: &Camera, settings: &DetectorSettings) -> Vec<Detection> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w < 16 || h < 16 || image.data.len() != w * h {
        return Vec::new();
    }
    // Components are found on a half-resolution image when tags are large enough (24
    // pixels or more where they are largest; the smallest, at the edges of a strongly
    // distorting lens, may then be missed); edges and codes are read at full
    // resolution.
    let decimate = if settings.side_px.1 >= 36.0 { 2 } else { 1 };
    let small = Small::new(image, decimate);
    let tile = ((settings.side_px.1 / decimate as f64 / 6.0).round() as usize).clamp(2, 16);
    let dark = small.threshold(tile, settings.min_contrast);
    let d = decimate as f64;
    let (side_min, side_max) = (settings.side_px.0 / d, settings.side_px.1 / d);
    let mut found: Vec<Detection> = Vec::new();
    let labelled = components(&dark, small.w, small.h);
    let candidate: Vec<bool> = labelled
        .components
        .iter()
        .map(|c| {
            let (bw, bh) = ((c.x1 - c.x0 + 1) as f64, (c.y1 - c.y0 + 1) as f64);
            // A tag seen whole: of its size, off the image's border, with its black
            // ring and cells filling a fair share of its box.
            bw.max(bh) >= side_min * 0.7
                && bw.max(bh) <= side_max * 1.45
                && c.x0 > 0
                && c.y0 > 0
                && c.x1 + 1 < small.w
                && c.y1 + 1 < small.h
                && c.pixels as f64 >= 0.25 * side_min * side_min
                && c.pixels as f64 <= side_max * side_max
                && c.pixels as f64 >= 0.2 * bw * bh
                && bw.max(bh) <= 2.0 * bw.min(bh)
                && (!settings.enclosing_only || c.holes() > 0)
        })
        .collect();
    for outline in labelled.outlines(&candidate) {
        let Some(quad) = quad_of(&outline, side_min) else {
            continue;
        };
        let quad_px = quad.map(|[x, y]| [x * d, y * d]);
        if !looks_like_tag(image, settings, &quad_px, decimate) {
            continue;
        }
        let Some(detection) = refine_and_decode(image, camera, settings, quad_px, d) else {
            continue;
        };
        match found.iter_mut().find(|f| f.id == detection.id) {
            Some(f) if f.edge_rms_m <= detection.edge_rms_m => {}
            Some(f) => *f = detection,
            None => found.push(detection),
        }
    }
    found.sort_by_key(|d| d.id);
    found
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// The convex hull (Andrew's monotone chain) of points given in order of `y`, then `x`.
fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p = points.to_vec();
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    let push = |hull: &mut Vec<[f64; 2]>, start: usize, q: [f64; 2]| {
        while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
        {
            hull.pop();
        }
        hull.push(q);
    };
    // The lower chain forwards, the upper one backwards.
    for &q in &p {
        push(&mut hull, 0, q);
    }
    hull.pop();
    let start = hull.len();
    for &q in p.iter().rev() {
        push(&mut hull, start, q);
    }
    hull.pop();
    hull
}

fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

/// The quadrilateral of a component: the hull's diameter and the hull points farthest
/// from it on either side; `None` unless the hull is nearly that quadrilateral and every
/// side is long enough.
fn quad_of(outline: &[[f64; 2]], side_min: f64) -> Option<[[f64; 2]; 4]> {
    let hull = convex_hull(outline);
    if hull.len() < 4 {
        return None;
    }
    let n = hull.len();
    let (mut best, mut bi, mut bj) = (0.0, 0, 0);
    for i in 0..n {
        for j in i + 1..n {
            let d = (hull[i][0] - hull[j][0]).powi(2) + (hull[i][1] - hull[j][1]).powi(2);
            if d > best {
                (best, bi, bj) = (d, i, j);
            }
        }
    }
    let farthest = |range: &mut dyn Iterator<Item = usize>| -> Option<usize> {
        range.max_by(|&a, &b| {
            cross(hull[bi], hull[bj], hull[a])
                .abs()
                .total_cmp(&cross(hull[bi], hull[bj], hull[b]).abs())
        })
    };
    let k = farthest(&mut (bi + 1..bj))?;
    let l = farthest(&mut (bj + 1..n).chain(0..bi))?;
    let quad = [hull[bi], hull[k], hull[bj], hull[l]];
    let area = polygon_area(&quad).abs();
    let hull_area = polygon_area(&hull).abs();
    if area <= 0.0 || area < 0.7 * hull_area {
        return None;
    }
    let sides: Vec<f64> = (0..4)
        .map(|i| {
            let (a, b) = (quad[i], quad[(i + 1) % 4]);
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .collect();
    let (shortest, longest) = sides
        .iter()
        .fold((f64::MAX, 0.0f64), |(s, l), &v| (s.min(v), l.max(v)));
    if shortest < 0.5 * side_min || longest > 3.0 * shortest {
        return None;
    }
    Some(quad)
}

/// Bilinear sample of the frame at continuous pixel coordinates (a pixel's centre at
/// `i + 0.5`), or `None` outside it.
fn sample(image: &GrayImage, p: [f64; 2]) -> Option<f64> {
    let (x, y) = (p[0] - 0.5, p[1] - 0.5);
    let (w, h) = (image.width as usize, image.height as usize);
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
        return None;
    }
    let (x0, y0) = ((x as usize).min(w - 2), (y as usize).min(h - 2));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xx: usize, yy: usize| image.data[yy * w + xx] as f64 / 256.0;
    let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
    let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

/// Continuous pixel coordinates → the ceiling plane in camera axes.
fn to_plane(camera: &Camera, p: [f64; 2]) -> Option<[f64; 2]> {
    camera.pixel_to_ceiling_in_camera([p[0] - 0.5, p[1] - 0.5])
}

/// The ceiling plane in camera axes → continuous pixel coordinates.
fn to_pixel(camera: &Camera, q: [f64; 2]) -> Option<[f64; 2]> {
    let p = camera.ceiling_in_camera_to_pixel(q)?;
    Some([p[0] + 0.5, p[1] + 0.5])
}

/// A line fitted to points: a point on it and its unit direction, and the RMS distance.
fn fit_line(points: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2], f64)> {
    let n = points.len() as f64;
    if points.len() < 4 {
        return None;
    }
    let c = points
        .iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let dir = [angle.cos(), angle.sin()];
    let rms = (points
        .iter()
        .map(|p| ((p[0] - c[0]) * dir[1] - (p[1] - c[1]) * dir[0]).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some((c, dir, rms))
}

fn intersect(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let ((p, d), (q, e)) = (a, b);
    let det = d[0] * e[1] - d[1] * e[0];
    if det.abs() < 1e-9 {
        return None;
    }
    let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / det;
    Some([p[0] + t * d[0], p[1] + t * d[1]])
}

/// Where along `normal` (pixels, outward positive) the grey level rises fastest, near
/// `point`: the peak of the central difference, to a fraction of a pixel.
fn edge_offset(
    image: &GrayImage,
    point: [f64; 2],
    normal: [f64; 2],
    reach: f64,
) -> Option<(f64, f64)> {
    const STEP: f64 = 0.25;
    let n = (reach / STEP).ceil() as i32;
    let mut profile = Vec::with_capacity(2 * n as usize + 1);
    for k in -n..=n {
        let s = k as f64 * STEP;
        profile.push(sample(
            image,
            [point[0] + s * normal[0], point[1] + s * normal[1]],
        )?);
    }
    // Difference over one pixel (4 steps), centred.
    let diff: Vec<f64> = (2..profile.len() - 2)
        .map(|i| profile[i + 2] - profile[i - 2])
        .collect();
    let (best, &peak) = diff.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    if best == 0 || best + 1 >= diff.len() || peak <= 0.0 {
        return None;
    }
    let (a, b, c) = (diff[best - 1], peak, diff[best + 1]);
    let denom = a - 2.0 * b + c;
    let frac = if denom < 0.0 {
        (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    let s = ((best + 2) as f64 + frac - n as f64) * STEP;
    Some((s, peak))
}

/// Edge points of the quad's four sides located in the image, lines fitted on the
/// ceiling plane, their crossings the corners; then the code read.
fn refine_and_decode(
    image: &GrayImage,
    camera: &Camera,
    settings: &DetectorSettings,
    quad_px: [[f64; 2]; 4],
    decimate: f64,
) -> Option<Detection> {
    let mut corners_plane = [[0.0; 2]; 4];
    for (c, p) in corners_plane.iter_mut().zip(quad_px) {
        *c = to_plane(camera, p)?;
    }
    let mut edge_rms = 0.0;
    // Twice: first along the straight sides of the hull's quad, then along the sides
    // as the lens bends them (straight on the ceiling).
    for pass in 0..2 {
        let side_px = (0..4)
            .map(|i| {
                let (a, b) = (
                    to_pixel(camera, corners_plane[i]),
                    to_pixel(camera, corners_plane[(i + 1) % 4]),
                );
                match (a, b) {
                    (Some(a), Some(b)) => (a[0] - b[0]).hypot(a[1] - b[1]),
                    _ => 0.0,
                }
            })
            .fold(f64::MAX, f64::min);
        if side_px.is_nan() || side_px < 0.5 * settings.side_px.0 {
            return None;
        }
        // The hull's corners are good to a pixel of the image the components were found
        // on: the first pass looks that far either way.
        let reach =
            (side_px / 8.0 * 0.6)
                .clamp(1.5, 6.0)
                .max(if pass == 0 { 1.5 * decimate } else { 0.0 });
        let centre = corners_plane
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0]);
        let mut lines = Vec::with_capacity(4);
        let mut rms_sum = 0.0;
        for i in 0..4 {
            let (a, b) = (corners_plane[i], corners_plane[(i + 1) % 4]);
            let samples = (side_px as usize).clamp(8, 64);
            let mut points = Vec::with_capacity(samples);
            for k in 0..samples {
                let t = 0.12 + 0.76 * (k as f64 + 0.5) / samples as f64;
                let q = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                // The outward normal in the image: from a point a little inside to a
                // point a little outside, on the plane.
                let dir = [b[0] - a[0], b[1] - a[1]];
                let len = dir[0].hypot(dir[1]);
                let mut out = [dir[1] / len, -dir[0] / len];
                if (q[0] - centre[0]) * out[0] + (q[1] - centre[1]) * out[1] < 0.0 {
                    out = [-out[0], -out[1]];
                }
                let eps = len * 0.01;
                let p = to_pixel(camera, q)?;
                let p_out = to_pixel(camera, [q[0] + eps * out[0], q[1] + eps * out[1]])?;
                let mut normal = [p_out[0] - p[0], p_out[1] - p[1]];
                let nl = normal[0].hypot(normal[1]);
                if nl <= 0.0 {
                    continue;
                }
                normal = [normal[0] / nl, normal[1] / nl];
                let Some((s, strength)) = edge_offset(image, p, normal, reach) else {
                    // A side that leaves the frame: the tag is not seen whole.
                    if sample(image, [p[0] + reach * normal[0], p[1] + reach * normal[1]]).is_none()
                        || sample(image, [p[0] - reach * normal[0], p[1] - reach * normal[1]])
                            .is_none()
                    {
                        return None;
                    }
                    continue;
                };
                if strength < settings.min_contrast * 0.25 {
                    continue;
                }
                if let Some(plane) = to_plane(camera, [p[0] + s * normal[0], p[1] + s * normal[1]])
                {
                    points.push(plane);
                }
            }
            if points.len() < samples / 2 {
                return None;
            }
            let (c, d, rms) = fit_line(&points)?;
            rms_sum += rms * rms;
            lines.push((c, d));
        }
        for i in 0..4 {
            corners_plane[i] = intersect(lines[(i + 3) % 4], lines[i])?;
        }
        edge_rms = (rms_sum / 4.0).sqrt();
    }
    // Positive signed area in pixel coordinates (the tag's own order, unmirrored).
    let mut corners_px = [[0.0; 2]; 4];
    for (p, q) in corners_px.iter_mut().zip(corners_plane) {
        *p = to_pixel(camera, q)?;
    }
    if polygon_area(&corners_px) < 0.0 {
        corners_px.reverse();
        corners_plane.reverse();
    }
    let (id, rotation, hamming, contrast) = decode(image, camera, settings, &corners_plane)?;
    corners_px.rotate_left(rotation);
    corners_plane.rotate_left(rotation);
    Some(Detection {
        id,
        corners_px: corners_px.map(|[x, y]| [x - 0.5, y - 0.5]),
        corners_in_camera: corners_plane,
        hamming,
        contrast,
        edge_rms_m: edge_rms,
    })
}

/// The projective map of the unit square onto a tag's four corners: the point at
/// `(u, v)` (0 to 1 across the black square, `u` from its first to its second corner,
/// `v` from its first to its fourth), its coefficients computed once per quad.
struct SquareToQuad {
    origin: [f64; 2],
    a: f64,
    b: f64,
    d: f64,
    e: f64,
    g: f64,
    h: f64,
}

impl SquareToQuad {
    fn new(q: &[[f64; 2]; 4]) -> SquareToQuad {
        let [p0, p1, p2, p3] = *q;
        let (sx, sy) = (p0[0] - p1[0] + p2[0] - p3[0], p0[1] - p1[1] + p2[1] - p3[1]);
        let (dx1, dy1) = (p1[0] - p2[0], p1[1] - p2[1]);
        let (dx2, dy2) = (p3[0] - p2[0], p3[1] - p2[1]);
        let det = dx1 * dy2 - dx2 * dy1;
        let (g, h) = if det.abs() < 1e-15 {
            (0.0, 0.0)
        } else {
            ((sx * dy2 - dx2 * sy) / det, (dx1 * sy - sx * dy1) / det)
        };
        SquareToQuad {
            origin: p0,
            a: p1[0] - p0[0] + g * p1[0],
            b: p3[0] - p0[0] + h * p3[0],
            d: p1[1] - p0[1] + g * p1[1],
            e: p3[1] - p0[1] + h * p3[1],
            g,
            h,
        }
    }

    #[inline]
    fn at(&self, u: f64, v: f64) -> [f64; 2] {
        let z = self.g * u + self.h * v + 1.0;
        [
            (self.a * u + self.b * v + self.origin[0]) / z,
            (self.d * u + self.e * v + self.origin[1]) / z,
        ]
    }
}

/// Mean grey level of the cell at `(column, row)` of the 8 x 8 square (-1 and 8: the
/// quiet zone around it), from five samples in its middle.
fn cell_value(
    image: &GrayImage,
    camera: &Camera,
    corners: &SquareToQuad,
    column: f64,
    row: f64,
) -> Option<f64> {
    let mut sum = 0.0;
    for (du, dv) in [
        (0.0, 0.0),
        (-0.25, -0.25),
        (0.25, -0.25),
        (0.25, 0.25),
        (-0.25, 0.25),
    ] {
        let q = corners.at((column + 0.5 + du) / 8.0, (row + 0.5 + dv) / 8.0);
        sum += sample(image, to_pixel(camera, q)?)?;
    }
    Some(sum / 5.0)
}

/// The id, the corner that is the tag's top-left, the bits wrong and the contrast, from
/// the tag's ceiling-plane corners (sampled through the camera model).
fn decode(
    image: &GrayImage,
    camera: &Camera,
    settings: &DetectorSettings,
    corners: &[[f64; 2]; 4],
) -> Option<(u32, usize, u32, f64)> {
    let square = SquareToQuad::new(corners);
    let mut cells = [[0.0f64; 8]; 8];
    for (row, cells_row) in cells.iter_mut().enumerate() {
        for (column, cell) in cells_row.iter_mut().enumerate() {
            *cell = cell_value(image, camera, &square, column as f64, row as f64)?;
        }
    }
    decode_cells(&cells, settings.min_contrast, settings.max_hamming)
}

/// Whether the hull's quad (in continuous pixels) looks like a tag before any
/// refinement: the cells sampled straight in the image (no lens) have a dark border and
/// decode within two more wrong bits than allowed. Rock, bolts and mesh fail here, at
/// the cost of 64 samples instead of a refinement.
fn looks_like_tag(
    image: &GrayImage,
    settings: &DetectorSettings,
    quad: &[[f64; 2]; 4],
    decimate: usize,
) -> bool {
    let square = SquareToQuad::new(quad);
    let mut cells = [[0.0f64; 8]; 8];
    for (row, cells_row) in cells.iter_mut().enumerate() {
        for (column, cell) in cells_row.iter_mut().enumerate() {
            let p = square.at((column as f64 + 0.5) / 8.0, (row as f64 + 0.5) / 8.0);
            match sample(image, p) {
                Some(v) => *cell = v,
                None => return false,
            }
        }
    }
    decode_cells(
        &cells,
        settings.min_contrast,
        settings.max_hamming + 2 * decimate as u32,
    )
    .is_some()
}

fn decode_cells(
    cells: &[[f64; 8]; 8],
    min_contrast: f64,
    max_hamming: u32,
) -> Option<(u32, usize, u32, f64)> {
    let mut border: Vec<f64> = Vec::with_capacity(28);
    let mut data: Vec<f64> = Vec::with_capacity(36);
    for (row, cells_row) in cells.iter().enumerate() {
        for (column, &v) in cells_row.iter().enumerate() {
            if row == 0 || row == 7 || column == 0 || column == 7 {
                border.push(v);
            } else {
                data.push(v);
            }
        }
    }
    let half = border.len() / 2;
    let black = *border.select_nth_unstable_by(half, f64::total_cmp).1;
    let tenth = data.len() * 9 / 10;
    let white = *data.select_nth_unstable_by(tenth, f64::total_cmp).1;
    let contrast = white - black;
    if contrast < min_contrast {
        return None;
    }
    let threshold = black + contrast / 2.0;
    if border.iter().filter(|&&v| v > threshold).count() > 3 {
        return None;
    }
    // The same bits read with each corner as the top-left: rotation r reads the cell
    // that sits at (column, row) of the tag when corner r is its top-left.
    let mut best: Option<(u32, usize, u32)> = None;
    for rotation in 0..4 {
        let mut code = 0u64;
        for i in 0..36 {
            let (c, r) = (BIT_X[i] as usize, BIT_Y[i] as usize);
            // Corner order is top-left, top-right, bottom-right, bottom-left; turning
            // the corners by one moves (c, r) to (r, 7 - c) in the sampled grid.
            let (mut sc, mut sr) = (c, r);
            for _ in 0..rotation {
                (sc, sr) = (7 - sr, sc);
            }
            let white = cells[sr][sc] > threshold;
            code = (code << 1) | white as u64;
        }
        for id in super::tag36h11::near(code, max_hamming) {
            let hamming = (code ^ CODES[id as usize]).count_ones();
            if hamming <= max_hamming && best.is_none_or(|b| hamming < b.2) {
                best = Some((id, rotation, hamming));
            }
        }
    }
    let (id, rotation, hamming) = best?;
    Some((id, rotation, hamming, contrast))
}
