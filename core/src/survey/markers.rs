//! `markers.csv`: fiducial markers fixed flat on the ceiling at surveyed poses (spec 3).
//! Read and checked here; `crate::markers` detects them in the frames and turns each
//! sighting into an anchor.

use super::table::{Table, write_csv};
use super::{Frame, Role};
use crate::error::Result;
use crate::geometry::Pose2;
use std::path::Path;

/// The marker families timtam detects.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MarkerFamily {
    /// AprilTag 36h11.
    Tag36h11,
}

impl MarkerFamily {
    pub fn as_str(&self) -> &'static str {
        match self {
            MarkerFamily::Tag36h11 => "tag36h11",
        }
    }

    /// How many codes the family has (ids are `0..count`).
    pub fn count(&self) -> u32 {
        match self {
            MarkerFamily::Tag36h11 => TAG36H11_CODES,
        }
    }
}

/// The tag36h11 family's code count (the detector's table, `markers::tag36h11::CODES`,
/// has exactly this many: checked where the table is).
pub const TAG36H11_CODES: u32 = 587;

/// One row of `markers.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Marker {
    pub marker_id: u32,
    pub family: MarkerFamily,
    /// `world_from_marker`: the tag's centre, and the world yaw of its `+x` axis (left
    /// to right edge of the family's reference image; `+y`, top to bottom, is at
    /// `theta + pi/2`).
    #[serde(with = "crate::geometry::pose_array")]
    pub world_from_marker: Pose2,
    /// Edge of the tag's black square, metres.
    pub size_m: f64,
    /// The level it is on; `None`: the survey's only (unnamed) level, or any level.
    pub level: Option<String>,
}

impl Marker {
    /// The world positions of the black square's corners, in the tag's order: top-left,
    /// top-right, bottom-right, bottom-left of the reference image.
    pub fn corners_in_world(&self) -> [[f64; 2]; 4] {
        let h = self.size_m / 2.0;
        [[-h, -h], [h, -h], [h, h], [-h, h]].map(|p| self.world_from_marker.transform(p))
    }

    /// Whether a frame on `level` can see it.
    pub fn on_level(&self, level: Option<&str>) -> bool {
        self.level.is_none() || self.level.as_deref() == level
    }
}

/// Tags smaller than this cannot be placed to a millimetre by any camera that maps.
const MIN_SIZE_M: f64 = 0.02;

pub(crate) fn read_markers(path: &Path, frames: &[Frame]) -> Result<Vec<Marker>> {
    let t = Table::read(path)?;
    let c_id = t.required("marker_id")?;
    let c_family = t.required("family")?;
    let (cx, cy, ct) = (t.required("x")?, t.required("y")?, t.required("theta")?);
    let c_size = t.required("size_m")?;
    let c_level = t.col("level");
    let levels: Vec<&str> = frames
        .iter()
        .filter(|f| f.role == Role::Reference)
        .filter_map(|f| f.level.as_deref())
        .collect();
    let mut out: Vec<Marker> = Vec::new();
    for row in &t.rows {
        let family = match t.req_str(row, c_family)? {
            "tag36h11" => MarkerFamily::Tag36h11,
            other => {
                return Err(t.err(
                    row,
                    "family",
                    format!(
                        "unknown marker family `{}` (timtam detects tag36h11)",
                        crate::error::shorten(other, 40)
                    ),
                ));
            }
        };
        let text = t.req_str(row, c_id)?;
        let marker_id = match text.parse::<u32>() {
            Ok(id) if id < family.count() => id,
            _ => {
                return Err(t.err(
                    row,
                    "marker_id",
                    format!(
                        "`{}` is not a {} id (0 to {})",
                        crate::error::shorten(text, 40),
                        family.as_str(),
                        family.count() - 1
                    ),
                ));
            }
        };
        let size_m = t.req_f64(row, c_size)?;
        if size_m < MIN_SIZE_M {
            return Err(t.err(
                row,
                "size_m",
                format!("{size_m} m is too small for a marker (at least {MIN_SIZE_M} m)"),
            ));
        }
        let level = t.str(row, c_level).map(str::to_string);
        if let Some(level) = &level
            && !levels.is_empty()
            && !levels.contains(&level.as_str())
        {
            return Err(t.err(
                row,
                "level",
                format!("no reference frame is on level `{level}`"),
            ));
        }
        if out
            .iter()
            .any(|m| m.marker_id == marker_id && m.family == family)
        {
            return Err(t.err(
                row,
                "marker_id",
                format!("marker {marker_id} is surveyed twice"),
            ));
        }
        out.push(Marker {
            marker_id,
            family,
            world_from_marker: Pose2::new(
                t.req_f64(row, cx)?,
                t.req_f64(row, cy)?,
                t.req_f64(row, ct)?,
            ),
            size_m,
            level,
        });
    }
    Ok(out)
}

pub(crate) fn write_markers(path: &Path, markers: &[Marker]) -> Result<()> {
    write_csv(
        path,
        &["marker_id", "family", "x", "y", "theta", "size_m", "level"],
        markers.iter().map(|m| {
            vec![
                m.marker_id.to_string(),
                m.family.as_str().to_string(),
                m.world_from_marker.x.to_string(),
                m.world_from_marker.y.to_string(),
                m.world_from_marker.theta.to_string(),
                m.size_m.to_string(),
                m.level.clone().unwrap_or_default(),
            ]
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<Marker>> {
        let dir = std::env::temp_dir().join(format!("timtam-markers-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("m{}.csv", text.len()));
        std::fs::write(&path, text).unwrap();
        read_markers(&path, &[])
    }

    #[test]
    fn reads_rows_and_names_the_bad_field() {
        let ok = parse("marker_id,family,x,y,theta,size_m\n7,tag36h11,1.5,-2,0.25,0.3\n").unwrap();
        assert_eq!(ok.len(), 1);
        assert_eq!(ok[0].marker_id, 7);
        assert_eq!(ok[0].world_from_marker, Pose2::new(1.5, -2.0, 0.25));
        let corners = ok[0].corners_in_world();
        assert!((corners[0][0] - corners[2][0]).hypot(corners[0][1] - corners[2][1]) > 0.42);
        let cases = [
            ("7,tag25h9,0,0,0,0.3", "family"),
            ("587,tag36h11,0,0,0,0.3", "marker_id"),
            ("x,tag36h11,0,0,0,0.3", "marker_id"),
            ("1,tag36h11,0,0,0,0.001", "size_m"),
            ("1,tag36h11,0,0,0,40", "size_m"),
            ("1,tag36h11,0,nan,0,0.3", "y"),
        ];
        for (row, field) in cases {
            let e = parse(&format!("marker_id,family,x,y,theta,size_m\n{row}\n"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("`{field}`")) && e.contains(":2"),
                "{row}: {e}"
            );
        }
        let e = parse(
            "marker_id,family,x,y,theta,size_m\n1,tag36h11,0,0,0,0.3\n1,tag36h11,1,0,0,0.3\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("twice") && e.contains(":3"), "{e}");
    }
}
