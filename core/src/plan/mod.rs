//! The mine plan and the mine grid (spec 4.9, v3). [`grid`] fits the survey-to-grid
//! transform through `control.csv`; [`dxf`] reads the plan's DXF drawing; [`Plan`] is
//! that drawing with each layer's kind (centreline, wall, other) and level from
//! `plan.json` or the layer's name; [`check`] measures a trajectory against the
//! centrelines (`timtam plan-check`).

pub mod check;
pub mod dxf;
pub mod grid;

pub use check::{PlacedPose, PlanCheck, check_against_plan};
pub use grid::{GridFit, GridTransform, fit_grid};

use crate::error::{FormatError, Location, Result, Warning};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What a layer of the plan draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LayerKind {
    /// The gallery's centreline as designed: what `plan-check` measures against.
    Centreline,
    /// The gallery's walls (ribs).
    Wall,
    Other,
}

impl LayerKind {
    /// The kind a layer's name says (spec 4.9): `CL`, `CENTRE` or `CENTER` anywhere in
    /// it (any case) is a centreline, `WALL` or `RIB` a wall, the rest other.
    pub fn from_layer_name(name: &str) -> LayerKind {
        let upper = name.to_uppercase();
        if ["CL", "CENTRE", "CENTER"].iter().any(|k| upper.contains(k)) {
            LayerKind::Centreline
        } else if ["WALL", "RIB"].iter().any(|k| upper.contains(k)) {
            LayerKind::Wall
        } else {
            LayerKind::Other
        }
    }

    pub fn as_str(&self) -> &'static str {
        match self {
            LayerKind::Centreline => "centreline",
            LayerKind::Wall => "wall",
            LayerKind::Other => "other",
        }
    }
}

/// One layer's entry in `plan.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerSpec {
    pub kind: LayerKind,
    #[serde(default)]
    pub level: Option<String>,
}

/// `plan.json`: `{"layers": {"NAME": {"kind": …, "level": …}}}`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanLayers {
    pub layers: BTreeMap<String, LayerSpec>,
}

/// A layer of the plan as read.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlanLayer {
    pub name: String,
    pub kind: LayerKind,
    /// `None`: the layer belongs to every level.
    pub level: Option<String>,
    /// Polylines on it.
    pub lines: usize,
}

/// A polyline of the plan in grid coordinates (easting, northing).
#[derive(Clone, Debug, PartialEq)]
pub struct PlanLine {
    /// Index into [`Plan::layers`].
    pub layer: usize,
    pub points_in_grid: Vec<[f64; 2]>,
}

/// What reading the plan found besides its lines.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PlanReport {
    /// Entities read, by type.
    pub read: BTreeMap<String, usize>,
    /// Entities not read, by type.
    pub skipped: BTreeMap<String, usize>,
    /// Layers of the layer table (or of `plan.json`) that hold no line.
    pub empty_layers: Vec<String>,
    pub warnings: Vec<String>,
}

impl PlanReport {
    /// The entities read, as `2 ARC, 6 LWPOLYLINE` (empty where none).
    pub fn read_text(&self) -> String {
        counts_text(&self.read)
    }

    /// The entities not read, the same way.
    pub fn skipped_text(&self) -> String {
        counts_text(&self.skipped)
    }
}

fn counts_text(counts: &BTreeMap<String, usize>) -> String {
    counts
        .iter()
        .map(|(kind, n)| format!("{n} {kind}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The mine plan: its layers with their kinds and levels, and their lines.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Plan {
    pub file: PathBuf,
    pub layers: Vec<PlanLayer>,
    pub lines: Vec<PlanLine>,
    pub report: PlanReport,
}

impl Plan {
    /// Reads a plan drawing and the layer kinds beside it: `<stem>.json` if there is
    /// one, else `plan.json` in the same folder, else the layers' names.
    pub fn load(dxf_path: &Path) -> Result<Plan> {
        let kinds = layers_file_for(dxf_path)
            .map(|p| read_plan_layers(&p))
            .transpose()?
            .unwrap_or_default();
        let drawing = dxf::read_dxf(dxf_path)?;
        Ok(Plan::from_drawing(dxf_path, drawing, &kinds))
    }

    /// The plan of a read drawing, its layers typed by `kinds` where it names them.
    pub fn from_drawing(file: &Path, drawing: dxf::DxfDrawing, kinds: &PlanLayers) -> Plan {
        let mut layers: Vec<PlanLayer> = Vec::new();
        let mut index: BTreeMap<String, usize> = BTreeMap::new();
        let mut layer_of = |name: &str, layers: &mut Vec<PlanLayer>| -> usize {
            *index.entry(name.to_string()).or_insert_with(|| {
                let (kind, level) = match kinds.layers.get(name) {
                    Some(spec) => (spec.kind, spec.level.clone()),
                    None => (LayerKind::from_layer_name(name), None),
                };
                layers.push(PlanLayer {
                    name: name.to_string(),
                    kind,
                    level,
                    lines: 0,
                });
                layers.len() - 1
            })
        };
        for name in drawing.layers.iter().chain(kinds.layers.keys()) {
            layer_of(name, &mut layers);
        }
        let mut lines = Vec::with_capacity(drawing.paths.len());
        for path in drawing.paths {
            let layer = layer_of(&path.layer, &mut layers);
            layers[layer].lines += 1;
            lines.push(PlanLine {
                layer,
                points_in_grid: path.points,
            });
        }
        let mut warnings: Vec<String> = drawing.warnings.iter().map(Warning::to_string).collect();
        let empty_layers: Vec<String> = layers
            .iter()
            .filter(|l| l.lines == 0)
            .map(|l| l.name.clone())
            .collect();
        let stray = stray_lines(&lines);
        if stray > 0 {
            warnings.push(format!(
                "{}: {stray} line{} more than {STRAY_KM} km from the rest of the plan (stray \
                 entities, or a drawing in two grids?)",
                file.display(),
                if stray == 1 { " lies" } else { "s lie" }
            ));
        }
        if !layers
            .iter()
            .any(|l| l.kind == LayerKind::Centreline && l.lines > 0)
        {
            warnings.push(format!(
                "{}: no centreline: no layer holding lines is named with CL, CENTRE or CENTER \
                 or given \"kind\": \"centreline\" in plan.json",
                file.display()
            ));
        }
        Plan {
            file: file.to_path_buf(),
            layers,
            lines,
            report: PlanReport {
                read: drawing.read,
                skipped: drawing.skipped,
                empty_layers,
                warnings,
            },
        }
    }

    /// The lines of one kind that a frame on `level` is measured against: those of
    /// layers on its level and of layers on every level.
    pub fn lines_for<'a>(
        &'a self,
        kind: LayerKind,
        level: Option<&'a str>,
    ) -> impl Iterator<Item = &'a PlanLine> + 'a {
        self.lines.iter().filter(move |l| {
            self.layers.get(l.layer).is_some_and(|layer| {
                layer.kind == kind && (layer.level.is_none() || layer.level.as_deref() == level)
            })
        })
    }

    /// The plan's extent in the grid: `[e_min, n_min, e_max, n_max]`.
    pub fn extent(&self) -> Option<[f64; 4]> {
        let mut it = self.lines.iter().flat_map(|l| l.points_in_grid.iter());
        let first = it.next()?;
        Some(it.fold([first[0], first[1], first[0], first[1]], |b, p| {
            [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ]
        }))
    }
}

/// A line farther than this from the median of the plan's lines is stray.
pub const STRAY_KM: f64 = 100.0;

/// How many lines lie more than [`STRAY_KM`] from the median of all lines' first points.
fn stray_lines(lines: &[PlanLine]) -> usize {
    let firsts: Vec<[f64; 2]> = lines
        .iter()
        .filter_map(|l| l.points_in_grid.first().copied())
        .collect();
    if firsts.len() < 3 {
        return 0;
    }
    let median = |k: usize| {
        let mut v: Vec<f64> = firsts.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let centre = [median(0), median(1)];
    firsts
        .iter()
        .filter(|p| (p[0] - centre[0]).hypot(p[1] - centre[1]) > STRAY_KM * 1000.0)
        .count()
}

/// The layer-kinds file of a plan drawing, if there is one.
pub fn layers_file_for(dxf_path: &Path) -> Option<PathBuf> {
    let own = dxf_path.with_extension("json");
    if own.is_file() {
        return Some(own);
    }
    let shared = dxf_path.parent()?.join("plan.json");
    shared.is_file().then_some(shared)
}

/// Reads `plan.json`.
pub fn read_plan_layers(path: &Path) -> Result<PlanLayers> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let layers: PlanLayers = FormatError::parse_json(path, &text)?;
    for (name, spec) in &layers.layers {
        if spec.level.as_deref().is_some_and(str::is_empty) {
            return Err(FormatError::invalid(
                Location::field(path, None, format!("layers.{name}.level")),
                "an empty level: leave `level` out for a layer of every level",
            ));
        }
    }
    Ok(layers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_names_give_kinds_and_plan_json_overrides_them() {
        for (name, kind) in [
            ("L1_CL", LayerKind::Centreline),
            ("drive centre", LayerKind::Centreline),
            ("CenterLine", LayerKind::Centreline),
            ("L1-WALLS", LayerKind::Wall),
            ("rib_l", LayerKind::Wall),
            ("STOPES", LayerKind::Other),
        ] {
            assert_eq!(LayerKind::from_layer_name(name), kind, "{name}");
        }
        let dir = tempfile::tempdir().unwrap();
        let dxf_path = dir.path().join("plan.dxf");
        std::fs::write(
            &dxf_path,
            "0\nSECTION\n2\nENTITIES\n0\nLINE\n8\nDESIGN\n10\n0\n20\n0\n11\n5\n21\n0\n0\nLINE\n8\nRIB_A\n10\n0\n20\n2\n11\n5\n21\n2\n0\nENDSEC\n0\nEOF\n",
        )
        .unwrap();
        let plan = Plan::load(&dxf_path).unwrap();
        assert!(
            plan.report
                .warnings
                .iter()
                .any(|w| w.contains("no centreline"))
        );
        std::fs::write(
            dir.path().join("plan.json"),
            r#"{"layers": {"DESIGN": {"kind": "centreline", "level": "L1"}, "UNUSED": {"kind": "wall"}}}"#,
        )
        .unwrap();
        let plan = Plan::load(&dxf_path).unwrap();
        assert!(
            plan.report.warnings.is_empty(),
            "{:?}",
            plan.report.warnings
        );
        assert_eq!(plan.lines_for(LayerKind::Centreline, Some("L1")).count(), 1);
        assert_eq!(plan.lines_for(LayerKind::Centreline, Some("L2")).count(), 0);
        assert_eq!(plan.lines_for(LayerKind::Wall, Some("L2")).count(), 1);
        assert_eq!(plan.report.empty_layers, ["UNUSED"]);
        assert_eq!(plan.extent(), Some([0.0, 0.0, 5.0, 2.0]));
        // A stray line at the origin of a plan in a seven-digit grid is named.
        std::fs::write(
            &dxf_path,
            "0\nSECTION\n2\nENTITIES\n0\nLINE\n8\nDESIGN\n10\n500000\n20\n7000000\n11\n500005\n21\n7000000\n0\nLINE\n8\nDESIGN\n10\n500005\n20\n7000000\n11\n500009\n21\n7000001\n0\nLINE\n8\nRIB\n10\n0\n20\n0\n11\n1\n21\n0\n0\nENDSEC\n0\nEOF\n",
        )
        .unwrap();
        let plan = Plan::load(&dxf_path).unwrap();
        assert!(
            plan.report
                .warnings
                .iter()
                .any(|w| w.contains("1 line lies more than 100 km")),
            "{:?}",
            plan.report.warnings
        );
        std::fs::write(
            dir.path().join("plan.json"),
            r#"{"layers": {"DESIGN": {"kind": "road"}}}"#,
        )
        .unwrap();
        let e = Plan::load(&dxf_path).unwrap_err().to_string();
        assert!(e.contains("plan.json") && e.contains("road"), "{e}");
    }
}
