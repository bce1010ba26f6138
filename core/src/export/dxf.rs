//! `timtam export-dxf` (spec 4.9, v3): a map for the mine's planning software as an
//! ASCII DXF (R2013): the trajectories (one LWPOLYLINE per run and level through the
//! reference poses), anchors and markers (POINTs with TEXT ids), changes (closed
//! LWPOLYLINEs) and each level's mapped outline, on the named layers, in the survey's
//! frame or (`grid`) the mine grid.

use crate::error::{FormatError, Location, Result};
use crate::map::Map;
use crate::plan::GridTransform;
use std::fmt::Write as _;
use std::path::Path;

pub const LAYER_TRAJECTORY: &str = "TIMTAM_TRAJECTORY";
pub const LAYER_ANCHORS: &str = "TIMTAM_ANCHORS";
pub const LAYER_MARKERS: &str = "TIMTAM_MARKERS";
pub const LAYER_CHANGES: &str = "TIMTAM_CHANGES";
pub const LAYER_EXTENT: &str = "TIMTAM_EXTENT";

/// The mapped outline is traced on cells this wide (metres).
pub const OUTLINE_CELL_M: f64 = 0.1;
/// Text height of ids, drawing units.
const TEXT_HEIGHT_M: f64 = 0.25;

/// What goes into the drawing, in the survey's frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DxfContent {
    /// One polyline per run and level: its name (`run 1 L1`) and points.
    pub trajectories: Vec<(String, Vec<[f64; 2]>)>,
    pub anchors: Vec<(String, [f64; 2])>,
    pub markers: Vec<(String, [f64; 2])>,
    /// Closed outlines (first point not repeated).
    pub changes: Vec<Vec<[f64; 2]>>,
    pub extents: Vec<Vec<[f64; 2]>>,
}

/// What was written.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DxfSummary {
    pub trajectories: usize,
    pub trajectory_vertices: usize,
    pub anchors: usize,
    pub markers: usize,
    pub changes: usize,
    pub outlines: usize,
}

/// A map's content for the drawing: its route from `reference_poses.csv` and the
/// surveys `map.json` names, the anchors and markers of its surveys, its changes, and
/// each level's outline traced from its validity layer.
pub fn content_of_map(map: &Map) -> Result<DxfContent> {
    let route = crate::pipeline::plan::MapRoute::of_map(map)?;
    let mut content = DxfContent::default();
    for (p, run) in route.poses.iter().zip(&route.runs) {
        let name = format!(
            "run {} {}",
            run + 1,
            p.level.as_deref().unwrap_or("(one level)")
        );
        let point = p.world_from_vehicle.translation();
        match content.trajectories.iter_mut().find(|(n, _)| *n == name) {
            Some((_, points)) => points.push(point),
            None => content.trajectories.push((name, vec![point])),
        }
    }
    for survey in &route.surveys {
        for a in survey.all_anchors() {
            content
                .anchors
                .push((a.frame_id.clone(), [a.pose.x, a.pose.y]));
        }
        for m in &survey.markers {
            content
                .markers
                .push((m.marker_id.to_string(), m.world_from_marker.translation()));
        }
    }
    for c in map.manifest.changes.iter().flatten() {
        content.changes.push(vec![
            [c.x_min, c.y_min],
            [c.x_max, c.y_min],
            [c.x_max, c.y_max],
            [c.x_min, c.y_max],
        ]);
    }
    for level in &map.manifest.levels {
        let validity = map.read_validity(level)?;
        let cell_px = ((OUTLINE_CELL_M / level.resolution_m).round() as usize).max(1);
        content.extents.extend(outline(
            &validity,
            level.width as usize,
            level.height as usize,
            cell_px,
            |c, q| {
                [
                    level.x_min + (c * cell_px) as f64 * level.resolution_m,
                    level.y_max - (q * cell_px) as f64 * level.resolution_m,
                ]
            },
        ));
    }
    Ok(content)
}

/// The outlines of the valid area of a 0/255 layer, on cells of `cell_px` pixels (a
/// cell is in where any of its pixels is): closed loops, the outer ones anticlockwise
/// in the world, holes clockwise, collinear vertices dropped. `corner(c, q)` gives a
/// cell corner's world position.
pub fn outline(
    validity: &[u8],
    width: usize,
    height: usize,
    cell_px: usize,
    corner: impl Fn(usize, usize) -> [f64; 2],
) -> Vec<Vec<[f64; 2]>> {
    let (cw, ch) = (width.div_ceil(cell_px), height.div_ceil(cell_px));
    let mut inside = vec![false; cw * ch];
    for q in 0..height {
        let row = &validity[q * width..(q + 1) * width];
        for (c, v) in row.iter().enumerate() {
            if *v != 0 {
                inside[(q / cell_px) * cw + c / cell_px] = true;
            }
        }
    }
    let is_in = |c: i64, q: i64| {
        c >= 0
            && q >= 0
            && (c as usize) < cw
            && (q as usize) < ch
            && inside[q as usize * cw + c as usize]
    };
    // Directed boundary edges between corners (column, row), with the inside on the
    // left in the world (rows run south): keyed by their start corner.
    let mut edges: std::collections::BTreeMap<(i64, i64), Vec<(i64, i64)>> = Default::default();
    for q in 0..ch as i64 {
        for c in 0..cw as i64 {
            if !is_in(c, q) {
                continue;
            }
            if !is_in(c, q - 1) {
                edges.entry((c + 1, q)).or_default().push((c, q));
            }
            if !is_in(c, q + 1) {
                edges.entry((c, q + 1)).or_default().push((c + 1, q + 1));
            }
            if !is_in(c - 1, q) {
                edges.entry((c, q)).or_default().push((c, q + 1));
            }
            if !is_in(c + 1, q) {
                edges.entry((c + 1, q + 1)).or_default().push((c + 1, q));
            }
        }
    }
    let mut loops = Vec::new();
    while let Some((&start, _)) = edges.iter().next() {
        let mut corners = vec![start];
        let mut at = start;
        while let Some(next) = edges.get_mut(&at).and_then(Vec::pop) {
            if edges.get(&at).is_some_and(Vec::is_empty) {
                edges.remove(&at);
            }
            at = next;
            if at == start {
                break;
            }
            corners.push(at);
        }
        // Drop the corners where the outline runs straight on.
        let n = corners.len();
        let kept: Vec<(i64, i64)> = (0..n)
            .filter(|&i| {
                let (a, b, c) = (corners[(i + n - 1) % n], corners[i], corners[(i + 1) % n]);
                (b.0 - a.0) * (c.1 - b.1) != (b.1 - a.1) * (c.0 - b.0)
            })
            .map(|i| corners[i])
            .collect();
        if kept.len() >= 3 {
            loops.push(
                kept.into_iter()
                    .map(|(c, q)| corner(c as usize, q as usize))
                    .collect(),
            );
        }
    }
    loops
}

/// Writes `content` as an ASCII DXF R2013 into `path` (atomically), in the grid where
/// `grid` is given.
pub fn write_dxf(
    path: &Path,
    content: &DxfContent,
    grid: Option<&GridTransform>,
) -> Result<DxfSummary> {
    let to = |p: [f64; 2]| grid.map_or(p, |g| g.grid_from_survey(p));
    let mut w = Writer::default();
    let mut summary = DxfSummary::default();
    for (_, points) in &content.trajectories {
        let points: Vec<[f64; 2]> = points.iter().map(|p| to(*p)).collect();
        w.lwpolyline(LAYER_TRAJECTORY, &points, false);
        summary.trajectories += 1;
        summary.trajectory_vertices += points.len();
    }
    for (layer, items, count) in [
        (LAYER_ANCHORS, &content.anchors, &mut summary.anchors),
        (LAYER_MARKERS, &content.markers, &mut summary.markers),
    ] {
        for (id, p) in items {
            let p = to(*p);
            w.point(layer, p);
            w.text(
                layer,
                [p[0] + TEXT_HEIGHT_M / 2.0, p[1] + TEXT_HEIGHT_M / 2.0],
                id,
            );
            *count += 1;
        }
    }
    for (layer, shapes, count) in [
        (LAYER_CHANGES, &content.changes, &mut summary.changes),
        (LAYER_EXTENT, &content.extents, &mut summary.outlines),
    ] {
        for shape in shapes {
            let points: Vec<[f64; 2]> = shape.iter().map(|p| to(*p)).collect();
            w.lwpolyline(layer, &points, true);
            *count += 1;
        }
    }
    let text = w.finish();
    crate::io::write_atomic(path, text.as_bytes())?;
    Ok(summary)
}

/// Checks what `content` holds can be written: every coordinate finite.
pub fn check_content(path: &Path, content: &DxfContent) -> Result<()> {
    let all = content
        .trajectories
        .iter()
        .flat_map(|(_, p)| p.iter())
        .chain(content.anchors.iter().map(|(_, p)| p))
        .chain(content.markers.iter().map(|(_, p)| p))
        .chain(content.changes.iter().flatten())
        .chain(content.extents.iter().flatten());
    for p in all {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(FormatError::invalid(
                Location::file(path),
                "a coordinate is not finite",
            ));
        }
    }
    Ok(())
}

/// Handles of the fixed objects; entities take theirs from `FIRST_ENTITY_HANDLE` on.
const MODEL_SPACE_RECORD: u32 = 0x1F;
const PAPER_SPACE_RECORD: u32 = 0x1B;
const FIRST_ENTITY_HANDLE: u32 = 0x100;

/// The ENTITIES section being written, with the handles it used.
struct Writer {
    entities: String,
    handle: u32,
}

impl Default for Writer {
    fn default() -> Self {
        Writer {
            entities: String::new(),
            handle: FIRST_ENTITY_HANDLE,
        }
    }
}

/// A text value on one line: DXF has no escape for line breaks.
fn one_line(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

impl Writer {
    fn entity(&mut self, kind: &str, layer: &str, subclass: &str) {
        let h = self.handle;
        self.handle += 1;
        let _ = write!(
            self.entities,
            "0\n{kind}\n5\n{h:X}\n330\n{MODEL_SPACE_RECORD:X}\n100\nAcDbEntity\n8\n{layer}\n100\n{subclass}\n"
        );
    }

    fn lwpolyline(&mut self, layer: &str, points: &[[f64; 2]], closed: bool) {
        self.entity("LWPOLYLINE", layer, "AcDbPolyline");
        let _ = write!(
            self.entities,
            "90\n{}\n70\n{}\n43\n0.0\n",
            points.len(),
            u8::from(closed)
        );
        for p in points {
            let _ = write!(self.entities, "10\n{}\n20\n{}\n", p[0], p[1]);
        }
    }

    fn point(&mut self, layer: &str, p: [f64; 2]) {
        self.entity("POINT", layer, "AcDbPoint");
        let _ = write!(self.entities, "10\n{}\n20\n{}\n30\n0.0\n", p[0], p[1]);
    }

    fn text(&mut self, layer: &str, p: [f64; 2], text: &str) {
        self.entity("TEXT", layer, "AcDbText");
        let _ = write!(
            self.entities,
            "10\n{}\n20\n{}\n30\n0.0\n40\n{TEXT_HEIGHT_M}\n1\n{}\n100\nAcDbText\n",
            p[0],
            p[1],
            one_line(text)
        );
    }

    fn finish(self) -> String {
        let layers = [
            ("0", 7),
            (LAYER_TRAJECTORY, 5),
            (LAYER_ANCHORS, 1),
            (LAYER_MARKERS, 6),
            (LAYER_CHANGES, 30),
            (LAYER_EXTENT, 8),
        ];
        let mut out = String::new();
        let mut handle = self.handle;
        let mut next = || {
            let h = handle;
            handle += 1;
            h
        };
        let _ = write!(
            out,
            "0\nSECTION\n2\nHEADER\n9\n$ACADVER\n1\nAC1027\n9\n$DWGCODEPAGE\n3\nANSI_1252\n9\n$INSUNITS\n70\n6\n9\n$MEASUREMENT\n70\n1\n9\n$HANDSEED\n5\nFFFFF\n0\nENDSEC\n"
        );
        out.push_str("0\nSECTION\n2\nCLASSES\n0\nENDSEC\n0\nSECTION\n2\nTABLES\n");
        let table = |out: &mut String, name: &str, handle: u32, count: usize| {
            let _ = write!(
                out,
                "0\nTABLE\n2\n{name}\n5\n{handle:X}\n330\n0\n100\nAcDbSymbolTable\n70\n{count}\n"
            );
        };
        table(&mut out, "VPORT", 8, 0);
        out.push_str("0\nENDTAB\n");
        table(&mut out, "LTYPE", 5, 3);
        for name in ["ByBlock", "ByLayer", "Continuous"] {
            let _ = write!(
                out,
                "0\nLTYPE\n5\n{:X}\n330\n5\n100\nAcDbSymbolTableRecord\n100\nAcDbLinetypeTableRecord\n2\n{name}\n70\n0\n3\n\n72\n65\n73\n0\n40\n0.0\n",
                next()
            );
        }
        out.push_str("0\nENDTAB\n");
        table(&mut out, "LAYER", 2, layers.len());
        for (name, colour) in layers {
            let _ = write!(
                out,
                "0\nLAYER\n5\n{:X}\n330\n2\n100\nAcDbSymbolTableRecord\n100\nAcDbLayerTableRecord\n2\n{name}\n70\n0\n62\n{colour}\n6\nContinuous\n370\n-3\n",
                next()
            );
        }
        out.push_str("0\nENDTAB\n");
        table(&mut out, "STYLE", 3, 1);
        let _ = write!(
            out,
            "0\nSTYLE\n5\n{:X}\n330\n3\n100\nAcDbSymbolTableRecord\n100\nAcDbTextStyleTableRecord\n2\nStandard\n70\n0\n40\n0.0\n41\n1.0\n50\n0.0\n71\n0\n42\n2.5\n3\ntxt\n4\n\n",
            next()
        );
        out.push_str("0\nENDTAB\n");
        for (name, h) in [("VIEW", 6), ("UCS", 7)] {
            table(&mut out, name, h, 0);
            out.push_str("0\nENDTAB\n");
        }
        table(&mut out, "APPID", 9, 1);
        let _ = write!(
            out,
            "0\nAPPID\n5\n{:X}\n330\n9\n100\nAcDbSymbolTableRecord\n100\nAcDbRegAppTableRecord\n2\nACAD\n70\n0\n",
            next()
        );
        out.push_str("0\nENDTAB\n");
        let _ = write!(
            out,
            "0\nTABLE\n2\nDIMSTYLE\n5\nA\n330\n0\n100\nAcDbSymbolTable\n70\n0\n100\nAcDbDimStyleTable\n71\n0\n0\nENDTAB\n"
        );
        table(&mut out, "BLOCK_RECORD", 1, 2);
        for (name, h) in [
            ("*Model_Space", MODEL_SPACE_RECORD),
            ("*Paper_Space", PAPER_SPACE_RECORD),
        ] {
            let _ = write!(
                out,
                "0\nBLOCK_RECORD\n5\n{h:X}\n330\n1\n100\nAcDbSymbolTableRecord\n100\nAcDbBlockTableRecord\n2\n{name}\n70\n0\n280\n1\n281\n0\n"
            );
        }
        out.push_str("0\nENDTAB\n0\nENDSEC\n");
        out.push_str("0\nSECTION\n2\nBLOCKS\n");
        for (name, owner) in [
            ("*Model_Space", MODEL_SPACE_RECORD),
            ("*Paper_Space", PAPER_SPACE_RECORD),
        ] {
            let _ = write!(
                out,
                "0\nBLOCK\n5\n{:X}\n330\n{owner:X}\n100\nAcDbEntity\n8\n0\n100\nAcDbBlockBegin\n2\n{name}\n70\n0\n10\n0.0\n20\n0.0\n30\n0.0\n3\n{name}\n1\n\n0\nENDBLK\n5\n{:X}\n330\n{owner:X}\n100\nAcDbEntity\n8\n0\n100\nAcDbBlockEnd\n",
                next(),
                next()
            );
        }
        out.push_str("0\nENDSEC\n0\nSECTION\n2\nENTITIES\n");
        out.push_str(&self.entities);
        out.push_str("0\nENDSEC\n0\nSECTION\n2\nOBJECTS\n");
        let (root, groups) = (next(), next());
        let _ = write!(
            out,
            "0\nDICTIONARY\n5\n{root:X}\n330\n0\n100\nAcDbDictionary\n281\n1\n3\nACAD_GROUP\n350\n{groups:X}\n0\nDICTIONARY\n5\n{groups:X}\n330\n{root:X}\n100\nAcDbDictionary\n281\n1\n"
        );
        out.push_str("0\nENDSEC\n0\nEOF\n");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_trace_the_valid_area_with_its_holes() {
        // 6 x 5 pixels, one cell each: a ring around a hole.
        #[rustfmt::skip]
        let v: Vec<u8> = [
            0, 0, 0, 0, 0, 0,
            0, 1, 1, 1, 1, 0,
            0, 1, 0, 0, 1, 0,
            0, 1, 1, 1, 1, 0,
            0, 0, 0, 0, 0, 0,
        ].iter().map(|&x| x * 255).collect();
        let loops = outline(&v, 6, 5, 1, |c, q| [c as f64, -(q as f64)]);
        assert_eq!(loops.len(), 2, "{loops:?}");
        let area = |l: &Vec<[f64; 2]>| {
            (0..l.len())
                .map(|i| {
                    let (a, b) = (l[i], l[(i + 1) % l.len()]);
                    a[0] * b[1] - b[0] * a[1]
                })
                .sum::<f64>()
                / 2.0
        };
        let mut areas: Vec<f64> = loops.iter().map(area).collect();
        areas.sort_by(f64::total_cmp);
        // The outer square 4 x 3 anticlockwise, the hole 2 x 1 clockwise.
        assert_eq!(areas, [-2.0, 12.0]);
        assert!(loops.iter().all(|l| l.len() == 4));
        // Cells of 2 pixels: the two upper rows of 3 cells have a pixel set each, the
        // last (the bottom pixel row) none: one 3 x 2 block, no hole.
        let loops = outline(&v, 6, 5, 2, |c, q| [c as f64, -(q as f64)]);
        assert_eq!(loops.len(), 1);
        assert_eq!(area(&loops[0]), 6.0);
    }

    #[test]
    fn the_drawing_reads_back_with_timtam_s_own_reader() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.dxf");
        let content = DxfContent {
            trajectories: vec![("run 1 L1".into(), vec![[0.0, 0.0], [1.5, 0.25], [3.0, 0.5]])],
            anchors: vec![("r00000".into(), [0.0, 0.0])],
            markers: vec![("7".into(), [1.0, 1.0])],
            changes: vec![vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]],
            extents: vec![vec![[-1.0, -1.0], [4.0, -1.0], [4.0, 1.0], [-1.0, 1.0]]],
        };
        let grid = GridTransform {
            scale: 1.0,
            rotation_rad: 0.5,
            e0: 512_345.678,
            n0: 7_234_567.891,
        };
        let summary = write_dxf(&path, &content, Some(&grid)).unwrap();
        assert_eq!(
            (
                summary.trajectory_vertices,
                summary.anchors,
                summary.outlines
            ),
            (3, 1, 1)
        );
        let read = crate::plan::dxf::read_dxf(&path).unwrap();
        assert!(read.warnings.is_empty(), "{:?}", read.warnings);
        assert_eq!(read.skipped.get("TEXT"), Some(&2));
        let trajectory = read
            .paths
            .iter()
            .find(|p| p.layer == LAYER_TRAJECTORY)
            .unwrap();
        for (got, want) in trajectory.points.iter().zip(&content.trajectories[0].1) {
            let want = grid.grid_from_survey(*want);
            assert!((got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9);
        }
        assert!(read.layers.iter().any(|l| l == LAYER_EXTENT));
    }
}
