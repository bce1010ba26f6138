//! A reader of ASCII DXF drawings for the mine plan (spec 4.9, v3): LINE, LWPOLYLINE
//! (with bulges), POLYLINE (2-D and 3-D, with its VERTEX and SEQEND), ARC and CIRCLE
//! flattened to [`CHORD_ERROR_M`], and INSERTs of blocks holding them (nested, scaled,
//! rotated, arrayed), all as polylines in the drawing's plan view. Every other entity
//! is counted and reported. Allocations follow the file's length, and what flattening
//! and block expansion add is capped ([`MAX_POINTS`], [`MAX_DEPTH`]).

use crate::error::{FormatError, Location, Result, Warning};
use std::collections::BTreeMap;
use std::path::Path;

mod geometry;
use geometry::{Affine, Expander};

/// The largest distance between a flattened arc and its chords, in drawing units.
pub const CHORD_ERROR_M: f64 = 0.01;
/// Coordinates beyond this (metres) are no mine grid: such an entity is skipped.
pub const MAX_COORDINATE: f64 = 1e8;
/// Blocks nest at most this deep (a block inserting itself is caught by this too).
pub const MAX_DEPTH: usize = 16;
/// At most this many vertices in all after flattening and block expansion.
pub const MAX_POINTS: usize = 20_000_000;
/// Block expansion visits at most this many entities in all (arrays of blocks of arrays
/// multiply).
pub const MAX_VISITS: usize = 10_000_000;
/// An arc is cut into at most this many chords.
const MAX_ARC_SEGMENTS: usize = 100_000;
/// A MINSERT array has at most this many copies.
const MAX_ARRAY: usize = 10_000;

const BINARY_SENTINEL: &[u8] = b"AutoCAD Binary DXF";

/// One polyline of the drawing, in its world coordinates (plan view); a closed one
/// repeats its first vertex at the end.
#[derive(Clone, Debug, PartialEq)]
pub struct DxfPath {
    pub layer: String,
    pub points: Vec<[f64; 2]>,
    pub closed: bool,
    /// The entity it came from (`LINE`, `ARC`, …; an INSERT's content keeps its own).
    pub entity: &'static str,
    /// The line of the file the entity starts on.
    pub line: u64,
}

/// What a drawing held.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DxfDrawing {
    pub paths: Vec<DxfPath>,
    /// The layers of the LAYER table, in order.
    pub layers: Vec<String>,
    /// Entities read, by type (INSERT counted once per insert).
    pub read: BTreeMap<String, usize>,
    /// Entities not read, by type (unknown types, 3-D meshes, entities out of the plan
    /// view, coordinates out of range).
    pub skipped: BTreeMap<String, usize>,
    pub warnings: Vec<Warning>,
}

/// Reads a DXF file.
pub fn read_dxf(path: &Path) -> Result<DxfDrawing> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_dxf(path, &bytes)
}

/// One group: its code, its value, and the line its code is on.
struct Group<'a> {
    code: i32,
    value: &'a str,
    line: u64,
}

/// Parses DXF text (`path` names it in errors and warnings).
pub fn parse_dxf(path: &Path, bytes: &[u8]) -> Result<DxfDrawing> {
    if bytes.starts_with(BINARY_SENTINEL) {
        return Err(FormatError::invalid(
            Location::file(path),
            "a binary DXF: timtam reads ASCII DXF (save the plan as ASCII DXF)",
        ));
    }
    let text = String::from_utf8_lossy(bytes);
    let mut lines = text.split('\n').map(|l| l.strip_suffix('\r').unwrap_or(l));
    let mut groups = Vec::new();
    let mut line = 0u64;
    let mut truncated = false;
    while let Some(code) = lines.next() {
        line += 1;
        let code_line = line;
        let code = code.trim();
        let Some(value) = lines.next() else {
            truncated = !code.is_empty();
            break;
        };
        line += 1;
        if code.is_empty() && value.trim().is_empty() {
            continue;
        }
        let code: i32 = code.parse().map_err(|_| {
            FormatError::invalid(
                Location::line(path, code_line),
                format!(
                    "expected a group code (an integer), found `{}`",
                    crate::error::shorten(code, 40)
                ),
            )
        })?;
        groups.push(Group {
            code,
            value: value.trim(),
            line: code_line,
        });
    }
    let mut drawing = DxfDrawing::default();
    let mut reader = Reader {
        path,
        groups: &groups,
        at: 0,
    };
    let mut blocks: BTreeMap<String, Vec<Entity>> = BTreeMap::new();
    let mut entities: Vec<Entity> = Vec::new();
    let mut saw_eof = false;
    while let Some(g) = reader.next() {
        match (g.code, g.value) {
            (0, "SECTION") => {
                let name = match reader.peek() {
                    Some(g) if g.code == 2 => {
                        reader.at += 1;
                        g.value
                    }
                    _ => "",
                };
                match name {
                    "TABLES" => read_tables(&mut reader, &mut drawing),
                    "BLOCKS" => read_blocks(&mut reader, &mut drawing, &mut blocks),
                    "ENTITIES" => entities.extend(read_entities(&mut reader, &mut drawing, None)),
                    _ => reader.skip_to_endsec(),
                }
            }
            (0, "EOF") => {
                saw_eof = true;
                break;
            }
            _ => {}
        }
    }
    if truncated || !saw_eof {
        drawing.warnings.push(Warning::new(
            &Location::line(path, line),
            "the file ends before its EOF marker: it may be truncated; what came before is read",
        ));
    }
    let mut expander = Expander {
        blocks: &blocks,
        points: 0,
        visits: 0,
        path,
        drawing: &mut drawing,
    };
    for entity in &entities {
        expander.emit(entity, &Affine::IDENTITY, None, 0)?;
    }
    Ok(drawing)
}

struct Reader<'a, 'b> {
    path: &'a Path,
    groups: &'b [Group<'b>],
    at: usize,
}

impl<'b> Reader<'_, 'b> {
    fn next(&mut self) -> Option<&'b Group<'b>> {
        let g = self.groups.get(self.at)?;
        self.at += 1;
        Some(g)
    }

    fn peek(&self) -> Option<&'b Group<'b>> {
        self.groups.get(self.at)
    }

    fn skip_to_endsec(&mut self) {
        while let Some(g) = self.next() {
            if g.code == 0 && g.value == "ENDSEC" {
                return;
            }
        }
    }

    /// The groups up to the next code 0.
    fn body(&mut self) -> &'b [Group<'b>] {
        let start = self.at;
        while self.peek().is_some_and(|g| g.code != 0) {
            self.at += 1;
        }
        &self.groups[start..self.at]
    }
}

fn read_tables(reader: &mut Reader, drawing: &mut DxfDrawing) {
    while let Some(g) = reader.next() {
        if g.code != 0 {
            continue;
        }
        match g.value {
            "ENDSEC" => return,
            "LAYER" => {
                let body = reader.body();
                // The TABLE header of the LAYER table is also `0 TABLE / 2 LAYER`; an
                // entry is `0 LAYER` with its name in code 2.
                if let Some(name) = body.iter().find(|g| g.code == 2)
                    && !drawing.layers.iter().any(|l| l == name.value)
                {
                    drawing.layers.push(name.value.to_string());
                }
            }
            _ => {}
        }
    }
}

fn read_blocks(
    reader: &mut Reader,
    drawing: &mut DxfDrawing,
    blocks: &mut BTreeMap<String, Vec<Entity>>,
) {
    while let Some(g) = reader.next() {
        if g.code != 0 {
            continue;
        }
        match g.value {
            "ENDSEC" => return,
            "BLOCK" => {
                let body = reader.body();
                let name = body.iter().find(|g| g.code == 2).map(|g| g.value);
                let base = [number(body, 10, 0.0), number(body, 20, 0.0)];
                let mut content = read_entities(reader, drawing, Some(base));
                if let Some(name) = name {
                    // A block defined twice: the later definition stands, as in CAD.
                    blocks
                        .entry(name.to_string())
                        .or_default()
                        .splice(.., content.drain(..));
                }
            }
            _ => {}
        }
    }
}

/// A plan-view shape before expansion, in its block's (or the drawing's) coordinates.
enum Shape {
    /// Vertices with the bulge of the segment that starts at each.
    Poly {
        vertices: Vec<([f64; 2], f64)>,
        closed: bool,
    },
    Arc {
        centre: [f64; 2],
        radius: f64,
        start_rad: f64,
        end_rad: f64,
    },
    Insert {
        block: String,
        at: [f64; 2],
        scale: [f64; 2],
        rotation_rad: f64,
        columns: usize,
        rows: usize,
        spacing: [f64; 2],
    },
}

struct Entity {
    kind: &'static str,
    layer: String,
    line: u64,
    shape: Shape,
}

fn number(body: &[Group], code: i32, default: f64) -> f64 {
    body.iter()
        .find(|g| g.code == code)
        .and_then(|g| g.value.parse::<f64>().ok())
        .unwrap_or(default)
}

fn integer(body: &[Group], code: i32) -> i64 {
    body.iter()
        .find(|g| g.code == code)
        .and_then(|g| g.value.parse::<i64>().ok())
        .unwrap_or(0)
}

/// The sign of the entity's extrusion direction's z (its object coordinate system's x
/// runs the other way where it points down); `None` where it is not vertical: the
/// entity is not drawn in the plan view.
fn plan_view(body: &[Group]) -> Option<f64> {
    let (x, y, z) = (
        number(body, 210, 0.0),
        number(body, 220, 0.0),
        number(body, 230, 1.0),
    );
    let len = (x * x + y * y + z * z).sqrt();
    if len.is_nan() || len <= 0.0 || (z / len).abs() < 1.0 - 1e-9 {
        return None;
    }
    Some(z.signum())
}

fn count(map: &mut BTreeMap<String, usize>, kind: &str) {
    *map.entry(kind.to_string()).or_default() += 1;
}

/// Reads entities up to ENDSEC (or ENDBLK within a block; `base` is the block's base
/// point, taken off its entities).
fn read_entities(
    reader: &mut Reader,
    drawing: &mut DxfDrawing,
    base: Option<[f64; 2]>,
) -> Vec<Entity> {
    let mut out = Vec::new();
    let shift = base.unwrap_or([0.0, 0.0]);
    let within_block = base.is_some();
    while let Some(g) = reader.next() {
        if g.code != 0 {
            continue;
        }
        let line = g.line;
        let kind = g.value;
        if kind == "ENDSEC" {
            // A block's section ended without its ENDBLK: step back so the caller sees it.
            if within_block {
                reader.at -= 1;
            }
            return out;
        }
        if kind == "ENDBLK" && within_block {
            reader.body();
            return out;
        }
        let body = reader.body();
        let layer = body
            .iter()
            .find(|g| g.code == 8)
            .map_or("0", |g| g.value)
            .to_string();
        let mut vertex_run = Vec::new();
        if kind == "POLYLINE" {
            while reader
                .peek()
                .is_some_and(|g| g.code == 0 && g.value == "VERTEX")
            {
                reader.at += 1;
                vertex_run.push(reader.body());
            }
            if reader
                .peek()
                .is_some_and(|g| g.code == 0 && g.value == "SEQEND")
            {
                reader.at += 1;
                reader.body();
            }
        }
        let Some((kind, shape)) = shape_of(kind, body, &vertex_run, shift) else {
            count(&mut drawing.skipped, kind);
            continue;
        };
        if !shape_in_range(&shape) {
            count(
                &mut drawing.skipped,
                &format!("{kind} (coordinates out of range)"),
            );
            drawing.warnings.push(Warning::new(
                &Location::line(reader.path, line),
                format!("{kind} skipped: a coordinate beyond {MAX_COORDINATE:e} m or not finite"),
            ));
            continue;
        }
        count(&mut drawing.read, kind);
        out.push(Entity {
            kind,
            layer,
            line,
            shape,
        });
    }
    out
}

fn shape_in_range(shape: &Shape) -> bool {
    let ok = |v: f64| v.is_finite() && v.abs() <= MAX_COORDINATE;
    match shape {
        Shape::Poly { vertices, .. } => vertices
            .iter()
            .all(|(p, b)| ok(p[0]) && ok(p[1]) && b.is_finite()),
        Shape::Arc {
            centre,
            radius,
            start_rad,
            end_rad,
        } => {
            ok(centre[0])
                && ok(centre[1])
                && ok(*radius)
                && start_rad.is_finite()
                && end_rad.is_finite()
        }
        Shape::Insert {
            at,
            scale,
            rotation_rad,
            spacing,
            ..
        } => {
            ok(at[0])
                && ok(at[1])
                && ok(scale[0])
                && ok(scale[1])
                && rotation_rad.is_finite()
                && ok(spacing[0])
                && ok(spacing[1])
        }
    }
}

fn shape_of(
    kind: &str,
    body: &[Group],
    vertex_run: &[&[Group]],
    shift: [f64; 2],
) -> Option<(&'static str, Shape)> {
    let at = |xc: i32, yc: i32, sign: f64| {
        [
            sign * number(body, xc, 0.0) - shift[0],
            number(body, yc, 0.0) - shift[1],
        ]
    };
    Some(match kind {
        "LINE" => (
            "LINE",
            Shape::Poly {
                vertices: vec![(at(10, 20, 1.0), 0.0), (at(11, 21, 1.0), 0.0)],
                closed: false,
            },
        ),
        "LWPOLYLINE" => {
            let sign = plan_view(body)?;
            let mut vertices: Vec<([f64; 2], f64)> = Vec::new();
            let mut x = None;
            for g in body {
                match g.code {
                    10 => x = g.value.parse::<f64>().ok(),
                    20 => {
                        let y = g.value.parse::<f64>().unwrap_or(f64::NAN);
                        let x = x.take().unwrap_or(f64::NAN);
                        vertices.push(([sign * x - shift[0], y - shift[1]], 0.0));
                    }
                    42 => {
                        if let Some(last) = vertices.last_mut() {
                            last.1 = sign * g.value.parse::<f64>().unwrap_or(0.0);
                        }
                    }
                    _ => {}
                }
            }
            (
                "LWPOLYLINE",
                Shape::Poly {
                    vertices,
                    closed: integer(body, 70) & 1 == 1,
                },
            )
        }
        "POLYLINE" => {
            let flags = integer(body, 70);
            // 16: a polygon mesh, 64: a polyface mesh — surfaces, not lines.
            if flags & (16 | 64) != 0 {
                return None;
            }
            // 8: a 3-D polyline, in world coordinates (its plan view is x, y).
            let sign = if flags & 8 != 0 {
                1.0
            } else {
                plan_view(body)?
            };
            let vertices = vertex_run
                .iter()
                .filter(|v| integer(v, 70) & 16 == 0) // spline frame control points
                .map(|v| {
                    (
                        [
                            sign * number(v, 10, f64::NAN) - shift[0],
                            number(v, 20, f64::NAN) - shift[1],
                        ],
                        sign * number(v, 42, 0.0),
                    )
                })
                .collect();
            (
                "POLYLINE",
                Shape::Poly {
                    vertices,
                    closed: flags & 1 == 1,
                },
            )
        }
        "ARC" | "CIRCLE" => {
            let sign = plan_view(body)?;
            let (mut start, mut end) = if kind == "ARC" {
                (
                    number(body, 50, 0.0).to_radians(),
                    number(body, 51, 360.0).to_radians(),
                )
            } else {
                (0.0, std::f64::consts::TAU)
            };
            if sign < 0.0 {
                // Mirrored in x: an anticlockwise arc from a to b becomes one from
                // π − b to π − a.
                (start, end) = (std::f64::consts::PI - end, std::f64::consts::PI - start);
            }
            (
                if kind == "ARC" { "ARC" } else { "CIRCLE" },
                Shape::Arc {
                    centre: at(10, 20, sign),
                    radius: number(body, 40, f64::NAN),
                    start_rad: start,
                    end_rad: end,
                },
            )
        }
        "INSERT" => {
            let sign = plan_view(body)?;
            let block = body.iter().find(|g| g.code == 2)?.value.to_string();
            (
                "INSERT",
                Shape::Insert {
                    block,
                    at: at(10, 20, sign),
                    scale: [sign * number(body, 41, 1.0), number(body, 42, 1.0)],
                    rotation_rad: sign * number(body, 50, 0.0).to_radians(),
                    columns: integer(body, 70).clamp(1, MAX_ARRAY as i64) as usize,
                    rows: integer(body, 71).clamp(1, MAX_ARRAY as i64) as usize,
                    spacing: [sign * number(body, 44, 0.0), number(body, 45, 0.0)],
                },
            )
        }
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dxf(body: &str) -> String {
        let mut s = String::from("0\nSECTION\n2\nENTITIES\n");
        s.push_str(body);
        s.push_str("0\nENDSEC\n0\nEOF\n");
        s
    }

    fn parse(text: &str) -> Result<DxfDrawing> {
        parse_dxf(Path::new("plan.dxf"), text.as_bytes())
    }

    #[test]
    fn reads_lines_polylines_arcs_and_circles() {
        let text = dxf(concat!(
            "0\nLINE\n8\nCL_MAIN\n10\n1\n20\n2\n30\n0\n11\n4\n21\n6\n31\n0\n",
            "0\nLWPOLYLINE\n8\nWALL\n90\n3\n70\n1\n10\n0\n20\n0\n10\n10\n20\n0\n10\n10\n20\n5\n",
            "0\nARC\n8\nCL_MAIN\n10\n0\n20\n0\n40\n10\n50\n0\n51\n90\n",
            "0\nCIRCLE\n8\nOTHER\n10\n5\n20\n5\n40\n1\n",
            "0\nTEXT\n8\nOTHER\n10\n0\n20\n0\n1\nhello\n",
            "0\nPOLYLINE\n8\nCL_3D\n66\n1\n70\n8\n0\nVERTEX\n8\nCL_3D\n10\n0\n20\n0\n30\n-5\n70\n32\n0\nVERTEX\n8\nCL_3D\n10\n3\n20\n4\n30\n-6\n70\n32\n0\nSEQEND\n",
        ));
        let d = parse(&text).unwrap();
        assert!(d.warnings.is_empty(), "{:?}", d.warnings);
        assert_eq!(d.paths.len(), 5);
        assert_eq!(d.paths[0].points, vec![[1.0, 2.0], [4.0, 6.0]]);
        let wall = &d.paths[1];
        assert!(wall.closed && wall.points.len() == 4 && wall.points[3] == [0.0, 0.0]);
        let arc = &d.paths[2];
        for p in &arc.points {
            assert!((p[0].hypot(p[1]) - 10.0).abs() < 1e-9);
        }
        // Chords of a 10 m arc within 1 cm: sagitta r (1 - cos(step / 2)).
        let step =
            (arc.points[1][0] - arc.points[0][0]).hypot(arc.points[1][1] - arc.points[0][1]) / 10.0;
        assert!(10.0 * (1.0 - (step / 2.0).cos()) <= CHORD_ERROR_M + 1e-9);
        assert!((arc.points.last().unwrap()[1] - 10.0).abs() < 1e-9);
        let circle = &d.paths[3];
        assert!(circle.closed && circle.points.len() > 8);
        assert_eq!(d.paths[4].points, vec![[0.0, 0.0], [3.0, 4.0]]);
        assert_eq!(d.skipped.get("TEXT"), Some(&1));
        assert_eq!(d.read.get("POLYLINE"), Some(&1));
    }

    #[test]
    fn a_bulge_is_an_arc_and_a_mirrored_arc_is_mirrored() {
        // A half circle of radius 1 from (0,0) to (2,0), anticlockwise: below the chord.
        let d = parse(&dxf(
            "0\nLWPOLYLINE\n8\nCL\n90\n2\n10\n0\n20\n0\n42\n1\n10\n2\n20\n0\n",
        ))
        .unwrap();
        let pts = &d.paths[0].points;
        assert!(pts.len() > 10);
        for p in pts {
            assert!(((p[0] - 1.0).hypot(p[1]) - 1.0).abs() < 1e-9, "{p:?}");
            assert!(p[1] <= 1e-9);
        }
        // An arc with extrusion (0,0,-1): OCS x is world -x.
        let d = parse(&dxf(
            "0\nARC\n8\nCL\n10\n5\n20\n0\n40\n1\n50\n0\n51\n90\n210\n0\n220\n0\n230\n-1\n",
        ))
        .unwrap();
        let pts = &d.paths[0].points;
        for p in pts {
            assert!(
                ((p[0] + 5.0).hypot(p[1]) - 1.0).abs() < 1e-9 && p[0] <= -5.0 + 1e-9,
                "{p:?}"
            );
        }
        // Tilted: not in the plan view.
        let d = parse(&dxf(
            "0\nCIRCLE\n8\nCL\n10\n0\n20\n0\n40\n1\n210\n1\n220\n0\n230\n1\n",
        ))
        .unwrap();
        assert!(d.paths.is_empty() && d.skipped.get("CIRCLE") == Some(&1));
    }

    #[test]
    fn inserts_place_blocks_with_their_layer() {
        let text = concat!(
            "0\nSECTION\n2\nBLOCKS\n",
            "0\nBLOCK\n8\n0\n2\nSEG\n70\n0\n10\n1\n20\n0\n",
            "0\nLINE\n8\n0\n10\n1\n20\n0\n11\n2\n21\n0\n",
            "0\nENDBLK\n8\n0\n",
            "0\nBLOCK\n8\n0\n2\nLOOP\n10\n0\n20\n0\n0\nINSERT\n8\n0\n2\nLOOP\n10\n0\n20\n0\n0\nENDBLK\n",
            "0\nENDSEC\n",
            "0\nSECTION\n2\nENTITIES\n",
            "0\nINSERT\n8\nCL_A\n2\nSEG\n10\n10\n20\n10\n41\n2\n42\n2\n50\n90\n",
            "0\nINSERT\n8\nCL_A\n2\nSEG\n10\n0\n20\n0\n70\n3\n44\n5\n",
            "0\nENDSEC\n0\nEOF\n"
        );
        let d = parse(text).unwrap();
        assert_eq!(d.paths.len(), 4);
        assert_eq!(d.paths[0].layer, "CL_A");
        // Block point (1,0)..(2,0), base (1,0): local (0,0)..(1,0), scaled by 2, turned
        // 90 degrees, at (10,10): (10,10)..(10,12).
        let p = &d.paths[0].points;
        assert!(
            (p[0][0] - 10.0).abs() < 1e-12 && (p[1][1] - 12.0).abs() < 1e-12,
            "{p:?}"
        );
        assert!((d.paths[3].points[0][0] - 10.0).abs() < 1e-12);
        let looping = format!(
            "{}0\nSECTION\n2\nENTITIES\n0\nINSERT\n8\nX\n2\nLOOP\n10\n0\n20\n0\n0\nENDSEC\n0\nEOF\n",
            &text[..text.find("0\nSECTION\n2\nENTITIES").unwrap()]
        );
        let e = parse(&looping).unwrap_err().to_string();
        assert!(e.contains("nest deeper"), "{e}");
    }

    #[test]
    fn bad_files_are_reported_not_crashed_on() {
        let e = parse_dxf(
            Path::new("plan.dxf"),
            b"AutoCAD Binary DXF\r\n\x1a\0\x00\x01",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("binary DXF") && e.contains("plan.dxf"), "{e}");
        let e = parse("0\nSECTION\nx\nENTITIES\n").unwrap_err().to_string();
        assert!(e.contains("plan.dxf:3") && e.contains("group code"), "{e}");
        let full = dxf(
            "0\nLINE\n8\nCL\n10\n0\n20\n0\n11\n1\n21\n0\n0\nLINE\n8\nCL\n10\n0\n20\n0\n11\n1\n21\n1\n",
        );
        let cut = &full[..full.len() - 30];
        let d = parse(cut).unwrap();
        assert!(
            d.warnings
                .iter()
                .any(|w| w.to_string().contains("truncated")),
            "{:?}",
            d.warnings
        );
        assert!(!d.paths.is_empty());
        let d = parse(&dxf(
            "0\nLINE\n8\nCL\n10\n1e12\n20\n0\n11\n1\n21\n0\n0\nHATCH\n8\nX\n",
        ))
        .unwrap();
        assert!(d.paths.is_empty());
        assert_eq!(d.skipped.get("LINE (coordinates out of range)"), Some(&1));
        assert_eq!(d.skipped.get("HATCH"), Some(&1));
        assert!(
            d.warnings[0].to_string().contains("plan.dxf:5"),
            "{:?}",
            d.warnings
        );
        // Every prefix of a valid file reads or fails cleanly.
        for end in 0..full.len() {
            let _ = parse_dxf(Path::new("plan.dxf"), &full.as_bytes()[..end]);
        }
    }

    #[test]
    fn layers_come_from_the_layer_table() {
        let text = concat!(
            "0\nSECTION\n2\nTABLES\n0\nTABLE\n2\nLAYER\n70\n2\n",
            "0\nLAYER\n2\nCL_L1\n70\n0\n62\n7\n6\nCONTINUOUS\n",
            "0\nLAYER\n2\nEMPTY\n70\n0\n",
            "0\nENDTAB\n0\nENDSEC\n0\nEOF\n"
        );
        let d = parse(text).unwrap();
        assert_eq!(d.layers, ["CL_L1", "EMPTY"]);
    }
}
