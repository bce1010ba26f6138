//! The plan-view geometry of the DXF reader: block inserts expanded through their
//! affine placements, polylines with their bulges and arcs flattened to chords, every
//! vertex counted against the reader's bounds.

use super::{
    CHORD_ERROR_M, DxfDrawing, DxfPath, Entity, MAX_ARC_SEGMENTS, MAX_ARRAY, MAX_COORDINATE,
    MAX_DEPTH, MAX_POINTS, MAX_VISITS, Shape,
};
use crate::error::{FormatError, Location, Result, Warning};
use std::collections::BTreeMap;
use std::path::Path;

/// `world_from_local`: `[a b c; d e f]`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Affine([f64; 6]);

impl Affine {
    pub(super) const IDENTITY: Affine = Affine([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let m = &self.0;
        [
            m[0] * p[0] + m[1] * p[1] + m[2],
            m[3] * p[0] + m[4] * p[1] + m[5],
        ]
    }

    fn then(&self, inner: &Affine) -> Affine {
        let (a, b) = (&self.0, &inner.0);
        Affine([
            a[0] * b[0] + a[1] * b[3],
            a[0] * b[1] + a[1] * b[4],
            a[0] * b[2] + a[1] * b[5] + a[2],
            a[3] * b[0] + a[4] * b[3],
            a[3] * b[1] + a[4] * b[4],
            a[3] * b[2] + a[4] * b[5] + a[5],
        ])
    }

    /// The largest factor it stretches a length by.
    fn max_scale(&self) -> f64 {
        let m = &self.0;
        m[0].hypot(m[3]).max(m[1].hypot(m[4]))
    }
}

pub(super) struct Expander<'a> {
    pub(super) blocks: &'a BTreeMap<String, Vec<Entity>>,
    pub(super) points: usize,
    pub(super) visits: usize,
    pub(super) path: &'a Path,
    pub(super) drawing: &'a mut DxfDrawing,
}

impl Expander<'_> {
    pub(super) fn emit(
        &mut self,
        entity: &Entity,
        world_from_local: &Affine,
        insert_layer: Option<&str>,
        depth: usize,
    ) -> Result<()> {
        self.visits += 1;
        if self.visits > MAX_VISITS {
            return Err(FormatError::invalid(
                Location::line(self.path, entity.line),
                format!("the plan's blocks expand to more than {MAX_VISITS} entities"),
            ));
        }
        // Entities on layer 0 inside a block take the layer of the INSERT.
        let layer = match insert_layer {
            Some(l) if entity.layer == "0" => l,
            _ => entity.layer.as_str(),
        };
        let tolerance = CHORD_ERROR_M / world_from_local.max_scale().max(1e-12);
        let (points, closed) = match &entity.shape {
            Shape::Poly { vertices, closed } => {
                (flatten_poly(vertices, *closed, tolerance), *closed)
            }
            Shape::Arc {
                centre,
                radius,
                start_rad,
                end_rad,
            } => {
                // Anticlockwise from start to end, in (0, 2π]; angles of any size.
                let mut sweep = (end_rad - start_rad).rem_euclid(std::f64::consts::TAU);
                if sweep.is_nan() || sweep <= 0.0 {
                    sweep = std::f64::consts::TAU;
                }
                let full = entity.kind == "CIRCLE";
                if full {
                    sweep = std::f64::consts::TAU;
                }
                (
                    arc_points(*centre, *radius, *start_rad, sweep, tolerance),
                    full,
                )
            }
            Shape::Insert {
                block,
                at,
                scale,
                rotation_rad,
                columns,
                rows,
                spacing,
            } => {
                let Some(content) = self.blocks.get(block) else {
                    self.drawing.warnings.push(Warning::new(
                        &Location::line(self.path, entity.line),
                        format!(
                            "INSERT of block `{}`, which the file does not define",
                            crate::error::shorten(block, 40)
                        ),
                    ));
                    return Ok(());
                };
                if depth >= MAX_DEPTH {
                    return Err(FormatError::invalid(
                        Location::line(self.path, entity.line),
                        format!(
                            "blocks nest deeper than {MAX_DEPTH} (a block that inserts itself?)"
                        ),
                    ));
                }
                if columns.saturating_mul(*rows) > MAX_ARRAY {
                    return Err(FormatError::invalid(
                        Location::line(self.path, entity.line),
                        format!(
                            "an INSERT array of {columns} × {rows} copies: more than {MAX_ARRAY}"
                        ),
                    ));
                }
                let (s, c) = rotation_rad.sin_cos();
                for row in 0..*rows {
                    for column in 0..*columns {
                        let (dx, dy) = (column as f64 * spacing[0], row as f64 * spacing[1]);
                        // at + R (offset + S p)
                        let local = Affine([
                            c * scale[0],
                            -s * scale[1],
                            at[0] + c * dx - s * dy,
                            s * scale[0],
                            c * scale[1],
                            at[1] + s * dx + c * dy,
                        ]);
                        let inner = world_from_local.then(&local);
                        for e in content {
                            self.emit(e, &inner, Some(layer), depth + 1)?;
                        }
                    }
                }
                return Ok(());
            }
        };
        if points.len() < 2 {
            return Ok(());
        }
        self.points += points.len();
        if self.points > MAX_POINTS {
            return Err(FormatError::invalid(
                Location::line(self.path, entity.line),
                format!("the plan flattens to more than {MAX_POINTS} vertices"),
            ));
        }
        self.drawing.paths.push(DxfPath {
            layer: layer.to_string(),
            points: points
                .into_iter()
                .map(|p| world_from_local.apply(p))
                .collect(),
            closed,
            entity: entity.kind,
            line: entity.line,
        });
        Ok(())
    }
}

/// A polyline's vertices with each bulged segment replaced by its arc's chords.
fn flatten_poly(vertices: &[([f64; 2], f64)], closed: bool, tolerance: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(vertices.len());
    let n = vertices.len();
    for i in 0..n {
        let (p, bulge) = vertices[i];
        out.push(p);
        let next = if i + 1 < n {
            vertices[i + 1].0
        } else if closed && n > 1 {
            vertices[0].0
        } else {
            break;
        };
        if bulge.abs() > 1e-12 {
            // The included angle is 4 atan(bulge), anticlockwise where positive.
            let angle = 4.0 * bulge.atan();
            let chord = (next[0] - p[0]).hypot(next[1] - p[1]);
            if chord <= 0.0 {
                continue;
            }
            let radius = chord / (2.0 * (angle / 2.0).sin().abs());
            // A bulge of a near-full turn puts the arc beyond any grid: drawn straight.
            if radius.is_nan() || radius > MAX_COORDINATE {
                continue;
            }
            let mid = [(p[0] + next[0]) / 2.0, (p[1] + next[1]) / 2.0];
            // The centre lies off the chord's midpoint, to the left for anticlockwise.
            // cos(θ/2) < 0 past a half turn: the centre is then across the chord.
            let d = radius * (angle / 2.0).cos();
            let (ux, uy) = ((next[0] - p[0]) / chord, (next[1] - p[1]) / chord);
            let side = angle.signum();
            let centre = [mid[0] - side * uy * d, mid[1] + side * ux * d];
            let start = (p[1] - centre[1]).atan2(p[0] - centre[0]);
            let arc = arc_points(centre, radius, start, angle, tolerance);
            // Inner points only: the ends are the vertices themselves.
            if arc.len() > 2 {
                out.extend_from_slice(&arc[1..arc.len() - 1]);
            }
        }
    }
    if closed && n > 1 {
        out.push(vertices[0].0);
    }
    out
}

/// Points along an arc from `start` through `sweep` (signed, radians), chords within
/// `tolerance` of the arc, both ends included.
fn arc_points(
    centre: [f64; 2],
    radius: f64,
    start: f64,
    sweep: f64,
    tolerance: f64,
) -> Vec<[f64; 2]> {
    if radius.is_nan() || radius <= 0.0 || !sweep.is_finite() {
        return Vec::new();
    }
    let step = if tolerance < radius {
        2.0 * (1.0 - tolerance / radius).acos()
    } else {
        std::f64::consts::FRAC_PI_2
    };
    let n = ((sweep.abs() / step).ceil() as usize).clamp(1, MAX_ARC_SEGMENTS);
    (0..=n)
        .map(|i| {
            let a = start + sweep * i as f64 / n as f64;
            [centre[0] + radius * a.cos(), centre[1] + radius * a.sin()]
        })
        .collect()
}
