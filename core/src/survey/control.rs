//! `control.csv` (spec 4.9, v3): points known both in the survey's own frame and in the
//! mine grid, from which `crate::plan::grid` fits the survey-to-grid transform. Read
//! and checked here: every error names the file, the line and the field.

use super::table::{Table, write_csv};
use crate::error::{FormatError, Location, Result};
use std::path::Path;

/// Two control points closer than this (in either frame) are one point given twice.
pub const COINCIDENT_M: f64 = 0.001;

/// The control points must spread at least this far (RMS distance from their centroid
/// in the survey's frame) to fix the grid's rotation: 1 cm of error on points a metre
/// apart turns the grid by 10 mrad, 10 cm at 10 m.
pub const MIN_SPREAD_M: f64 = 1.0;

/// One row of `control.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControlPoint {
    pub point_id: String,
    /// In the survey's own world frame.
    pub point_in_survey: [f64; 2],
    /// Easting and northing in the mine grid.
    pub point_in_grid: [f64; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_z: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
    /// The line of `control.csv` it was read from (0 when it was not read from one).
    #[serde(skip)]
    pub line: u64,
}

/// Reads `control.csv`: at least two points, each id once, no two points in one
/// place, spread enough to fix a rotation.
pub fn read_control(path: &Path) -> Result<Vec<ControlPoint>> {
    let t = Table::read(path)?;
    let (cid, cx, cy, ce, cn) = (
        t.required("point_id")?,
        t.required("x")?,
        t.required("y")?,
        t.required("grid_e")?,
        t.required("grid_n")?,
    );
    let (cz, cl) = (t.col("grid_z"), t.col("level"));
    let mut out: Vec<ControlPoint> = Vec::new();
    for row in &t.rows {
        let point_id = t.req_str(row, cid)?.to_string();
        if let Some(first) = out.iter().find(|p| p.point_id == point_id) {
            return Err(t.err(
                row,
                "point_id",
                format!(
                    "point `{point_id}` appears twice (first on line {})",
                    first.line
                ),
            ));
        }
        let point = ControlPoint {
            point_id,
            point_in_survey: [t.req_f64(row, cx)?, t.req_f64(row, cy)?],
            point_in_grid: [t.req_f64(row, ce)?, t.req_f64(row, cn)?],
            grid_z: t.f64(row, cz)?,
            level: t.str(row, cl).map(str::to_string),
            line: row.line,
        };
        let near = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < COINCIDENT_M;
        for other in &out {
            let (field, same) = if near(other.point_in_survey, point.point_in_survey) {
                ("x", "survey")
            } else if near(other.point_in_grid, point.point_in_grid) {
                ("grid_e", "grid")
            } else {
                continue;
            };
            return Err(t.err(
                row,
                field,
                format!(
                    "point `{}` is in the same {same} position as `{}` (line {}): a control \
                     point given twice fixes nothing",
                    point.point_id, other.point_id, other.line
                ),
            ));
        }
        out.push(point);
    }
    if out.len() < 2 {
        return Err(FormatError::invalid(
            Location::file(path),
            format!(
                "{} control point{}: the grid transform needs at least 2",
                out.len(),
                if out.len() == 1 { "" } else { "s" }
            ),
        ));
    }
    let spread = spread_m(&out);
    if spread < MIN_SPREAD_M {
        return Err(FormatError::invalid(
            Location::file(path),
            format!(
                "the control points lie within {spread:.3} m (RMS) of their centre: too close \
                 together to fix the grid's rotation (at least {MIN_SPREAD_M} m)"
            ),
        ));
    }
    Ok(out)
}

/// RMS distance of the points from their centroid, in the survey's frame.
pub fn spread_m(points: &[ControlPoint]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let n = points.len() as f64;
    let cx = points.iter().map(|p| p.point_in_survey[0]).sum::<f64>() / n;
    let cy = points.iter().map(|p| p.point_in_survey[1]).sum::<f64>() / n;
    let ss: f64 = points
        .iter()
        .map(|p| (p.point_in_survey[0] - cx).powi(2) + (p.point_in_survey[1] - cy).powi(2))
        .sum();
    (ss / n).sqrt()
}

pub(crate) fn write_control(path: &Path, points: &[ControlPoint]) -> Result<()> {
    write_csv(
        path,
        &["point_id", "x", "y", "grid_e", "grid_n", "grid_z", "level"],
        points.iter().map(|p| {
            vec![
                p.point_id.clone(),
                p.point_in_survey[0].to_string(),
                p.point_in_survey[1].to_string(),
                p.point_in_grid[0].to_string(),
                p.point_in_grid[1].to_string(),
                p.grid_z.map(|z| z.to_string()).unwrap_or_default(),
                p.level.clone().unwrap_or_default(),
            ]
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(name: &str, text: &str) -> Result<Vec<ControlPoint>> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        read_control(&path)
    }

    const HEADER: &str = "point_id,x,y,grid_e,grid_n\n";

    #[test]
    fn reads_points_and_names_the_bad_field() {
        let ok = parse(
            "control.csv",
            "point_id,x,y,grid_e,grid_n,grid_z,level\nA,0,0,512000.5,7234000.25,-310.5,L1\nB,10,0,512010.5,7234000.25,,\n",
        )
        .unwrap();
        assert_eq!(ok.len(), 2);
        assert_eq!(ok[0].point_in_grid, [512000.5, 7234000.25]);
        assert_eq!(ok[0].grid_z, Some(-310.5));
        assert_eq!(ok[0].level.as_deref(), Some("L1"));
        assert_eq!((ok[1].grid_z, ok[1].line), (None, 3));

        let cases: [(&str, &str, &str); 6] = [
            ("A,0,0,1,1\nB,x,0,2,2\n", "`x`", "expected a number"),
            ("A,0,0,1,1\nB,5,0,2,nan\n", "`grid_n`", "finite"),
            ("A,0,0,1,1\nB,5,0,2e9,2\n", "`grid_e`", "range"),
            ("A,0,0,1,1\nA,5,0,6,1\n", "`point_id`", "twice"),
            ("A,0,0,1,1\nB,0,0.0004,6,1\n", "`x`", "same survey position"),
            ("A,0,0,1,1\nB,5,0,1,1\n", "`grid_e`", "same grid position"),
        ];
        for (rows, field, what) in cases {
            let e = parse("control.csv", &format!("{HEADER}{rows}"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("control.csv:3") && e.contains(field) && e.contains(what),
                "{rows}: {e}"
            );
        }
        let e = parse("control.csv", &format!("{HEADER}A,0,0,1,1\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("control.csv") && e.contains("at least 2"), "{e}");
        let e = parse(
            "control.csv",
            &format!("{HEADER}A,0,0,1,1\nB,0.5,0.2,1.5,1.2\n"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("too close together"), "{e}");
        let e = parse("control.csv", "point_id,x,y,grid_e\nA,0,0,1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`grid_n`") && e.contains("missing"), "{e}");
    }

    #[test]
    fn writes_what_it_reads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("control.csv");
        std::fs::write(
            &path,
            format!("{HEADER}P1,1.25,-3,512000.125,7234000.5\nP2,40,2,512038.9,7234011\n"),
        )
        .unwrap();
        let points = read_control(&path).unwrap();
        let again = dir.path().join("again.csv");
        write_control(&again, &points).unwrap();
        assert_eq!(read_control(&again).unwrap(), points);
    }
}
