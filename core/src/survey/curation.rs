//! A curator's edits of a survey: frames left out of the map (`exclusions.csv`) and
//! polygons on the ceiling (`masks.geojson`) where no frame writes the mosaic
//! (`no_map`: hanging cables, a parked machine) or where the refinement does not look
//! (`no_match`: surfaces that change). Read and checked here; the pose solve and the
//! mosaic build apply the exclusions and `no_map`, the refinement map `no_match`.

use super::table::{Table, write_csv};
use super::{Frame, Role};
use crate::error::{FormatError, Location, Result};
use std::path::Path;

/// One row of `exclusions.csv`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Exclusion {
    pub frame_id: String,
    pub reason: String,
}

/// What a mask does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskKind {
    /// No frame writes the mosaic inside.
    NoMap,
    /// The mosaic is kept; the refinement's score (and registration) ignores it.
    NoMatch,
}

impl MaskKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            MaskKind::NoMap => "no_map",
            MaskKind::NoMatch => "no_match",
        }
    }
}

/// A polygon of `masks.geojson`, in world `x, y` metres.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mask {
    pub kind: MaskKind,
    /// The level it is on; `None`: every level.
    pub level: Option<String>,
    /// The outer ring, then any holes; each closed (last position = first).
    pub rings: Vec<Vec<[f64; 2]>>,
}

impl Mask {
    /// Whether the mask is on `level` (a mask without a level is on all of them).
    pub fn on_level(&self, level: Option<&str>) -> bool {
        self.level.is_none() || self.level.as_deref() == level
    }

    /// Whether `point` is inside (even-odd over the rings: holes are outside).
    pub fn contains(&self, point: [f64; 2]) -> bool {
        let [x, y] = point;
        let mut inside = false;
        for ring in &self.rings {
            for w in ring.windows(2) {
                let ([x0, y0], [x1, y1]) = (w[0], w[1]);
                if (y0 > y) != (y1 > y) && x < x0 + (y - y0) / (y1 - y0) * (x1 - x0) {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// `[x_min, y_min, x_max, y_max]` of the outer ring.
    pub fn bounds(&self) -> [f64; 4] {
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for &[x, y] in self.rings.first().map(Vec::as_slice).unwrap_or(&[]) {
            b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
        }
        b
    }
}

/// The masks of `kind` on `level`.
pub fn masks_on<'a>(
    masks: &'a [Mask],
    kind: MaskKind,
    level: Option<&'a str>,
) -> impl Iterator<Item = &'a Mask> + 'a {
    masks
        .iter()
        .filter(move |m| m.kind == kind && m.on_level(level))
}

/// Calls `inside(i)` for every pixel of a `width` × `height` block of the global pixel
/// grid at `(c0, q0)` (resolution `r`) whose centre lies in one of `masks`, `i` being
/// its row-major index in the block. Row by row over each mask's bounds: the cost is
/// the masked area, not the block's.
pub fn for_pixels_inside<'a>(
    masks: impl Iterator<Item = &'a Mask>,
    r: f64,
    (c0, q0): (i64, i64),
    (width, height): (usize, usize),
    mut inside: impl FnMut(usize),
) {
    for mask in masks {
        let [x0, y0, x1, y1] = mask.bounds();
        if !(x0 <= x1 && y0 <= y1) {
            continue;
        }
        // Pixel (c, q) has its centre at ((c + 0.5) r, -(q + 0.5) r).
        let col = |x: f64| (x / r - 0.5 - c0 as f64).floor();
        let row = |y: f64| (-y / r - 0.5 - q0 as f64).floor();
        let (i0, i1) = (col(x0).max(0.0), (col(x1) + 1.0).min(width as f64 - 1.0));
        let (j0, j1) = (row(y1).max(0.0), (row(y0) + 1.0).min(height as f64 - 1.0));
        if i0 > i1 || j0 > j1 {
            continue;
        }
        for j in j0 as usize..=j1 as usize {
            let y = -((q0 + j as i64) as f64 + 0.5) * r;
            for i in i0 as usize..=i1 as usize {
                let x = ((c0 + i as i64) as f64 + 0.5) * r;
                if mask.contains([x, y]) {
                    inside(j * width + i);
                }
            }
        }
    }
}

pub(crate) fn read_exclusions(path: &Path, frames: &[Frame]) -> Result<Vec<Exclusion>> {
    let t = Table::read(path)?;
    let c_id = t.required("frame_id")?;
    let c_reason = t.col("reason");
    let mut out: Vec<Exclusion> = Vec::new();
    for row in &t.rows {
        let frame_id = t.req_str(row, c_id)?.to_string();
        if !frames.iter().any(|f| f.frame_id == frame_id) {
            return Err(t.err(
                row,
                "frame_id",
                format!("no frame `{frame_id}` in frames.csv"),
            ));
        }
        if out.iter().any(|e| e.frame_id == frame_id) {
            return Err(t.err(
                row,
                "frame_id",
                format!("frame `{frame_id}` is excluded twice"),
            ));
        }
        let reason = t.str(row, c_reason).unwrap_or("").trim().to_string();
        out.push(Exclusion { frame_id, reason });
    }
    Ok(out)
}

pub(crate) fn write_exclusions(path: &Path, exclusions: &[Exclusion]) -> Result<()> {
    write_csv(
        path,
        &["frame_id", "reason"],
        exclusions
            .iter()
            .map(|e| vec![e.frame_id.clone(), e.reason.clone()]),
    )
}

/// Coordinates beyond this are refused (the range of a coordinate in the CSVs).
const COORDINATE_LIMIT: f64 = 1e7;
/// Positions per ring at most (a hand-drawn polygon has tens).
const MAX_POSITIONS: usize = 100_000;

/// Reads `masks.geojson`; `levels` are the survey's levels (`None` for the unnamed one).
pub(crate) fn read_masks(path: &Path, frames: &[Frame]) -> Result<Vec<Mask>> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_masks(path, &text, frames)
}

pub(crate) fn parse_masks(path: &Path, text: &str, frames: &[Frame]) -> Result<Vec<Mask>> {
    let doc: serde_json::Value = FormatError::parse_json(path, text)?;
    let err = |field: String, message: String| {
        FormatError::invalid(Location::field(path, None, field), message)
    };
    if doc.get("type").and_then(|t| t.as_str()) != Some("FeatureCollection") {
        return Err(err(
            "type".into(),
            "expected a GeoJSON FeatureCollection".into(),
        ));
    }
    let Some(features) = doc.get("features").and_then(|f| f.as_array()) else {
        return Err(err(
            "features".into(),
            "expected an array of features".into(),
        ));
    };
    let mut levels: Vec<&str> = frames
        .iter()
        .filter(|f| f.role == Role::Reference)
        .filter_map(|f| f.level.as_deref())
        .collect();
    levels.sort_unstable();
    levels.dedup();
    let mut masks = Vec::with_capacity(features.len().min(10_000));
    for (i, feature) in features.iter().enumerate() {
        let at = |what: &str| format!("features[{i}]{what}");
        let props = feature.get("properties");
        let kind = match props.and_then(|p| p.get("kind")).and_then(|k| k.as_str()) {
            Some("no_map") => MaskKind::NoMap,
            Some("no_match") => MaskKind::NoMatch,
            Some(other) => {
                return Err(err(
                    at(".properties.kind"),
                    format!(
                        "`{}` is not a mask kind (no_map or no_match)",
                        crate::error::shorten(other, 40)
                    ),
                ));
            }
            None => {
                return Err(err(
                    at(".properties.kind"),
                    "missing: no_map or no_match".into(),
                ));
            }
        };
        let level = match props.and_then(|p| p.get("level")) {
            None | Some(serde_json::Value::Null) => None,
            Some(serde_json::Value::String(l)) => {
                if !levels.contains(&l.as_str()) {
                    let known = if levels.is_empty() {
                        "the survey has a single unnamed level".to_string()
                    } else {
                        format!("frames.csv has {}", levels.join(", "))
                    };
                    return Err(err(
                        at(".properties.level"),
                        format!("unknown level `{}` ({known})", crate::error::shorten(l, 40)),
                    ));
                }
                Some(l.clone())
            }
            Some(_) => return Err(err(at(".properties.level"), "expected a string".into())),
        };
        let geometry = feature.get("geometry");
        let gtype = geometry
            .and_then(|g| g.get("type"))
            .and_then(|t| t.as_str());
        if gtype != Some("Polygon") {
            return Err(err(
                at(".geometry.type"),
                format!(
                    "expected a Polygon, found {}",
                    gtype.map_or("none".to_string(), |t| crate::error::shorten(t, 40))
                ),
            ));
        }
        let Some(raw_rings) = geometry
            .and_then(|g| g.get("coordinates"))
            .and_then(|c| c.as_array())
            .filter(|r| !r.is_empty())
        else {
            return Err(err(
                at(".geometry.coordinates"),
                "expected an array of rings".into(),
            ));
        };
        let mut rings = Vec::with_capacity(raw_rings.len().min(64));
        for (r, raw) in raw_rings.iter().enumerate() {
            let field = at(&format!(".geometry.coordinates[{r}]"));
            let ring = parse_ring(raw).map_err(|m| err(field.clone(), m))?;
            check_ring(&ring).map_err(|m| err(field, m))?;
            rings.push(ring);
        }
        masks.push(Mask { kind, level, rings });
    }
    Ok(masks)
}

/// Whether a mask's rings are each closed, with an area and not crossing themselves:
/// what reading `masks.geojson` checks, for masks drawn by hand.
pub fn check_mask(mask: &Mask) -> std::result::Result<(), String> {
    if mask.rings.is_empty() {
        return Err("the mask has no ring".into());
    }
    for (r, ring) in mask.rings.iter().enumerate() {
        check_ring(ring).map_err(|why| {
            if r == 0 {
                why
            } else {
                format!("hole {r}: {why}")
            }
        })?;
    }
    Ok(())
}

fn parse_ring(raw: &serde_json::Value) -> std::result::Result<Vec<[f64; 2]>, String> {
    let Some(positions) = raw.as_array() else {
        return Err("expected an array of positions".into());
    };
    if positions.len() > MAX_POSITIONS {
        return Err(format!(
            "{} positions: at most {MAX_POSITIONS}",
            positions.len()
        ));
    }
    let mut ring = Vec::with_capacity(positions.len());
    for (k, p) in positions.iter().enumerate() {
        let xy = p.as_array().and_then(|a| {
            let x = a.first()?.as_f64()?;
            let y = a.get(1)?.as_f64()?;
            Some([x, y])
        });
        match xy {
            Some([x, y]) if x.abs() <= COORDINATE_LIMIT && y.abs() <= COORDINATE_LIMIT => {
                ring.push([x, y])
            }
            Some(_) => {
                return Err(format!(
                    "position {k} is outside the plausible range of a coordinate (±{COORDINATE_LIMIT} m)"
                ));
            }
            None => return Err(format!("position {k} is not [x, y]")),
        }
    }
    Ok(ring)
}

/// A ring must be closed, have three corners at least, enclose an area and not cross
/// itself.
fn check_ring(ring: &[[f64; 2]]) -> std::result::Result<(), String> {
    if ring.len() < 4 {
        return Err(format!(
            "{} positions: a closed ring needs 4 at least (3 corners and the first again)",
            ring.len()
        ));
    }
    if ring.first() != ring.last() {
        return Err("the ring is open: its last position is not its first".into());
    }
    let n = ring.len() - 1;
    for a in 0..n {
        for b in a + 1..n {
            // Neighbouring edges share a corner; the first and last edges too.
            if b == a + 1 || (a == 0 && b == n - 1) {
                continue;
            }
            if segments_cross(ring[a], ring[a + 1], ring[b], ring[b + 1]) {
                return Err(format!(
                    "the ring intersects itself: edge {a} (from ({:.3}, {:.3})) meets edge {b} (from ({:.3}, {:.3}))",
                    ring[a][0], ring[a][1], ring[b][0], ring[b][1]
                ));
            }
        }
    }
    let area: f64 = ring
        .windows(2)
        .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
        .sum::<f64>()
        / 2.0;
    if area.abs() < 1e-12 {
        return Err("the ring encloses no area".into());
    }
    Ok(())
}

/// Whether segments `p0 p1` and `q0 q1` touch or cross.
fn segments_cross(p0: [f64; 2], p1: [f64; 2], q0: [f64; 2], q1: [f64; 2]) -> bool {
    let orient = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        let v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if v.abs() < 1e-15 {
            0
        } else {
            v.signum() as i32
        }
    };
    let on = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        c[0] >= a[0].min(b[0])
            && c[0] <= a[0].max(b[0])
            && c[1] >= a[1].min(b[1])
            && c[1] <= a[1].max(b[1])
    };
    let (o1, o2, o3, o4) = (
        orient(p0, p1, q0),
        orient(p0, p1, q1),
        orient(q0, q1, p0),
        orient(q0, q1, p1),
    );
    if o1 != o2 && o3 != o4 {
        return true;
    }
    (o1 == 0 && on(p0, p1, q0))
        || (o2 == 0 && on(p0, p1, q1))
        || (o3 == 0 && on(q0, q1, p0))
        || (o4 == 0 && on(q0, q1, p1))
}

/// The masks as a GeoJSON FeatureCollection (what `masks.geojson` holds).
pub fn masks_to_geojson(masks: &[Mask]) -> serde_json::Value {
    let features: Vec<serde_json::Value> = masks
        .iter()
        .map(|m| {
            let mut props = serde_json::Map::new();
            props.insert("kind".into(), m.kind.as_str().into());
            if let Some(l) = &m.level {
                props.insert("level".into(), l.clone().into());
            }
            serde_json::json!({
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Polygon", "coordinates": m.rings},
            })
        })
        .collect();
    serde_json::json!({"type": "FeatureCollection", "features": features})
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames() -> Vec<Frame> {
        let mut f = Frame::odometry_only("a".into(), 0.0, crate::geometry::Pose2::IDENTITY);
        f.level = Some("L1".into());
        vec![f]
    }

    fn parse(text: &str) -> Result<Vec<Mask>> {
        parse_masks(Path::new("masks.geojson"), text, &frames())
    }

    fn polygon(kind: &str, level: &str, ring: &str) -> String {
        format!(
            r#"{{"type":"FeatureCollection","features":[{{"type":"Feature","properties":{{"kind":"{kind}"{level}}},"geometry":{{"type":"Polygon","coordinates":[{ring}]}}}}]}}"#
        )
    }

    #[test]
    fn a_square_with_a_hole_contains_what_it_should() {
        let text = polygon(
            "no_map",
            r#","level":"L1""#,
            "[[0,0],[4,0],[4,4],[0,4],[0,0]],[[1,1],[1,2],[2,2],[2,1],[1,1]]",
        );
        let masks = parse(&text).unwrap();
        let m = &masks[0];
        assert_eq!((m.kind, m.level.as_deref()), (MaskKind::NoMap, Some("L1")));
        assert!(m.contains([3.0, 3.0]) && !m.contains([1.5, 1.5]) && !m.contains([5.0, 1.0]));
        assert!(m.on_level(Some("L1")) && !m.on_level(Some("L2")));
        assert_eq!(m.bounds(), [0.0, 0.0, 4.0, 4.0]);
        let again = parse(&masks_to_geojson(&masks).to_string()).unwrap();
        assert_eq!(again, masks);
    }

    #[test]
    fn bad_polygons_are_named_by_feature() {
        let open = parse(&polygon("no_map", "", "[[0,0],[1,0],[1,1],[0,1]]")).unwrap_err();
        assert!(
            open.to_string()
                .contains("features[0].geometry.coordinates[0]")
                && open.to_string().contains("open"),
            "{open}"
        );
        let bowtie = parse(&polygon("no_map", "", "[[0,0],[2,2],[2,0],[0,2],[0,0]]")).unwrap_err();
        assert!(bowtie.to_string().contains("intersects itself"), "{bowtie}");
        let flat = parse(&polygon("no_map", "", "[[0,0],[1,0],[2,0],[0,0]]")).unwrap_err();
        assert!(
            flat.to_string().contains("no area") || flat.to_string().contains("itself"),
            "{flat}"
        );
        let level = parse(&polygon(
            "no_map",
            r#","level":"L9""#,
            "[[0,0],[1,0],[1,1],[0,0]]",
        ))
        .unwrap_err();
        assert!(
            level
                .to_string()
                .contains("unknown level `L9` (frames.csv has L1)"),
            "{level}"
        );
        let kind = parse(&polygon("keep_out", "", "[[0,0],[1,0],[1,1],[0,0]]")).unwrap_err();
        assert!(
            kind.to_string().contains("features[0].properties.kind"),
            "{kind}"
        );
        let far = parse(&polygon("no_map", "", "[[0,0],[1e9,0],[1,1],[0,0]]")).unwrap_err();
        assert!(far.to_string().contains("plausible range"), "{far}");
        let point = r#"{"type":"FeatureCollection","features":[{"type":"Feature","properties":{"kind":"no_map"},"geometry":{"type":"Point","coordinates":[0,0]}}]}"#;
        assert!(
            parse(point)
                .unwrap_err()
                .to_string()
                .contains("expected a Polygon, found Point")
        );
    }
}
