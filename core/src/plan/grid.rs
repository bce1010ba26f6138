//! The survey-to-grid transform (spec 4.9, v3): the least-squares 2-D similarity from
//! the survey's own frame to the mine grid through the control points of
//! `control.csv`, with every point's residual and the points far off the others' fit
//! named as suspect. `map.json` records it under `grid`.

use crate::survey::ControlPoint;
use serde::{Deserialize, Serialize};

/// A fitted scale outside this range is not a survey in metres against a grid in
/// metres (feet give 0.3048): refused rather than applied.
pub const SCALE_RANGE: (f64, f64) = (0.5, 2.0);

/// A control point is suspect where the fit of the other points misses it by more than
/// this many times the RMS of those points' own residuals, and by more than
/// [`SUSPECT_FLOOR_M`].
pub const SUSPECT_FACTOR: f64 = 3.0;
pub const SUSPECT_FLOOR_M: f64 = 0.05;

/// `grid_from_survey`: `[e, n] = scale · R(rotation_rad) · [x, y] + [e0, n0]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridTransform {
    pub scale: f64,
    pub rotation_rad: f64,
    /// Easting and northing of the survey frame's origin.
    pub e0: f64,
    pub n0: f64,
}

impl GridTransform {
    /// The survey's own frame: no grid.
    pub const IDENTITY: GridTransform = GridTransform {
        scale: 1.0,
        rotation_rad: 0.0,
        e0: 0.0,
        n0: 0.0,
    };

    /// A point of the survey's world frame in the grid.
    pub fn grid_from_survey(&self, point_in_survey: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.rotation_rad.sin_cos();
        let [x, y] = point_in_survey;
        [
            self.scale * (c * x - s * y) + self.e0,
            self.scale * (s * x + c * y) + self.n0,
        ]
    }

    /// A grid point in the survey's world frame.
    pub fn survey_from_grid(&self, point_in_grid: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.rotation_rad.sin_cos();
        let (e, n) = (
            (point_in_grid[0] - self.e0) / self.scale,
            (point_in_grid[1] - self.n0) / self.scale,
        );
        [c * e + s * n, -s * e + c * n]
    }

    /// A heading of the survey's frame as a heading in the grid (radians from east).
    pub fn heading_in_grid(&self, theta_in_survey: f64) -> f64 {
        crate::geometry::wrap_angle(theta_in_survey + self.rotation_rad)
    }

    /// The 2×3 affine matrix `[a, b, c; d, e, f]` of `grid_from_survey`
    /// (`e = a x + b y + c`, `n = d x + e y + f`), as GDAL's geotransforms and world
    /// files take it.
    pub fn affine(&self) -> [f64; 6] {
        let (s, c) = self.rotation_rad.sin_cos();
        [
            self.scale * c,
            -self.scale * s,
            self.e0,
            self.scale * s,
            self.scale * c,
            self.n0,
        ]
    }
}

/// One control point's fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlResidual {
    pub point_id: String,
    /// Distance in the grid between the point's grid coordinates and where the fit puts
    /// its survey coordinates.
    pub residual_m: f64,
    /// The same, for the fit of the other points only (null where they are too few to
    /// fit without it).
    pub left_out_residual_m: Option<f64>,
    pub suspect: bool,
}

/// `map.json`'s `grid`: the transform, how it was fitted, and each point's residual.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridFit {
    #[serde(flatten)]
    pub transform: GridTransform,
    /// Scale held at 1 (`--rigid-grid`).
    pub rigid: bool,
    /// RMS of the residuals.
    pub rms_m: f64,
    pub control: Vec<ControlResidual>,
}

impl std::fmt::Display for GridFit {
    /// `scale 1.000160, rotation 35.1475°, survey origin at E … N …; 5 control points,
    /// RMS 1.6 mm` (`(held)` after the scale of a rigid fit).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.transform;
        write!(
            f,
            "scale {:.6}{}, rotation {:.4}°, survey origin at E {:.3} N {:.3}; {} control points, RMS {:.1} mm",
            t.scale,
            if self.rigid { " (held)" } else { "" },
            t.rotation_rad.to_degrees(),
            t.e0,
            t.n0,
            self.control.len(),
            1000.0 * self.rms_m
        )
    }
}

/// Why a grid could not be fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    #[error("{0} control points: the grid transform needs at least 2")]
    TooFew(usize),
    #[error(
        "the control points fit the grid with a scale of {scale:.4}: the survey and the grid \
         are not both in metres"
    )]
    Scale { scale: f64 },
    #[error("the control points are degenerate: they fix no rotation")]
    Degenerate,
}

/// The least-squares similarity (`rigid`: rotation and translation only) through the
/// control points, with each point's residual and suspects named.
pub fn fit_grid(points: &[ControlPoint], rigid: bool) -> Result<GridFit, GridError> {
    if points.len() < 2 {
        return Err(GridError::TooFew(points.len()));
    }
    let transform = fit_transform(points, rigid)?;
    if !rigid && !(SCALE_RANGE.0..=SCALE_RANGE.1).contains(&transform.scale) {
        return Err(GridError::Scale {
            scale: transform.scale,
        });
    }
    let miss = |t: &GridTransform, p: &ControlPoint| {
        let [e, n] = t.grid_from_survey(p.point_in_survey);
        (e - p.point_in_grid[0]).hypot(n - p.point_in_grid[1])
    };
    // A point is checked against the fit of the others where at least three others fix
    // it with some redundancy: it is suspect where that fit misses it by more than
    // SUSPECT_FACTOR times the RMS of its own points' residuals (and SUSPECT_FLOOR_M).
    let control: Vec<ControlResidual> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let others: Vec<ControlPoint> = points
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, q)| q.clone())
                .collect();
            let left_out = (others.len() >= 3)
                .then(|| fit_transform(&others, rigid).ok())
                .flatten()
                .map(|t| {
                    let spread = (others.iter().map(|q| miss(&t, q).powi(2)).sum::<f64>()
                        / others.len() as f64)
                        .sqrt();
                    (miss(&t, p), spread)
                });
            ControlResidual {
                point_id: p.point_id.clone(),
                residual_m: miss(&transform, p),
                left_out_residual_m: left_out.map(|(r, _)| r),
                suspect: left_out
                    .is_some_and(|(r, spread)| r > (SUSPECT_FACTOR * spread).max(SUSPECT_FLOOR_M)),
            }
        })
        .collect();
    let rms_m =
        (control.iter().map(|c| c.residual_m.powi(2)).sum::<f64>() / control.len() as f64).sqrt();
    Ok(GridFit {
        transform,
        rigid,
        rms_m,
        control,
    })
}

/// The grid of a survey: its `control.csv` fitted with `model`; `None` where it has no
/// control points. A fit that cannot be a survey in metres is an error naming the file.
pub fn survey_grid(
    survey: &crate::survey::Survey,
    model: crate::params::GridModel,
) -> crate::error::Result<Option<GridFit>> {
    if survey.control.is_empty() {
        return Ok(None);
    }
    fit_grid(&survey.control, model == crate::params::GridModel::Rigid)
        .map(Some)
        .map_err(|e| {
            crate::error::FormatError::invalid(
                crate::error::Location::file(survey.root.join("control.csv")),
                e.to_string(),
            )
        })
}

/// The closed-form least-squares fit (Umeyama's, in two dimensions), on coordinates
/// taken about their centroids so that seven-digit northings lose no precision.
fn fit_transform(points: &[ControlPoint], rigid: bool) -> Result<GridTransform, GridError> {
    let n = points.len() as f64;
    let mean = |f: &dyn Fn(&ControlPoint) -> f64| points.iter().map(f).sum::<f64>() / n;
    let (sx, sy) = (
        mean(&|p| p.point_in_survey[0]),
        mean(&|p| p.point_in_survey[1]),
    );
    let (ge, gn) = (mean(&|p| p.point_in_grid[0]), mean(&|p| p.point_in_grid[1]));
    let (mut dot, mut cross, mut norm) = (0.0, 0.0, 0.0);
    for p in points {
        let (x, y) = (p.point_in_survey[0] - sx, p.point_in_survey[1] - sy);
        let (e, g) = (p.point_in_grid[0] - ge, p.point_in_grid[1] - gn);
        dot += x * e + y * g;
        cross += x * g - y * e;
        norm += x * x + y * y;
    }
    if norm <= 0.0 || dot.hypot(cross) <= 0.0 {
        return Err(GridError::Degenerate);
    }
    let rotation_rad = cross.atan2(dot);
    let scale = if rigid { 1.0 } else { dot.hypot(cross) / norm };
    let mut t = GridTransform {
        scale,
        rotation_rad,
        e0: 0.0,
        n0: 0.0,
    };
    let [e, g] = t.grid_from_survey([sx, sy]);
    t.e0 = ge - e;
    t.n0 = gn - g;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(id: &str, x: f64, y: f64, t: &GridTransform, noise: [f64; 2]) -> ControlPoint {
        let [e, n] = t.grid_from_survey([x, y]);
        ControlPoint {
            point_id: id.into(),
            point_in_survey: [x, y],
            point_in_grid: [e + noise[0], n + noise[1]],
            grid_z: None,
            level: None,
            line: 0,
        }
    }

    const TRUTH: GridTransform = GridTransform {
        scale: 1.0004,
        rotation_rad: 2.3,
        e0: 512_345.678,
        n0: 7_234_567.891,
    };

    #[test]
    fn recovers_a_similarity_and_names_the_point_far_off() {
        let pts: Vec<ControlPoint> = [
            (0.0, 0.0, [0.004, -0.002]),
            (40.0, 1.0, [-0.003, 0.001]),
            (38.0, 25.0, [0.002, 0.003]),
            (3.0, 30.0, [-0.001, -0.004]),
            (20.0, 12.0, [0.0, 0.002]),
        ]
        .iter()
        .enumerate()
        .map(|(i, &(x, y, noise))| point(&format!("P{i}"), x, y, &TRUTH, noise))
        .collect();
        let fit = fit_grid(&pts, false).unwrap();
        assert!((fit.transform.scale - TRUTH.scale).abs() < 2e-4, "{fit:?}");
        assert!((fit.transform.rotation_rad - TRUTH.rotation_rad).abs() < 2e-4);
        let [e, n] = fit.transform.grid_from_survey([20.0, 12.0]);
        let [te, tn] = TRUTH.grid_from_survey([20.0, 12.0]);
        assert!((e - te).hypot(n - tn) < 0.005);
        assert!(fit.rms_m < 0.005 && fit.control.iter().all(|c| !c.suspect));
        let back = fit.transform.survey_from_grid([e, n]);
        assert!((back[0] - 20.0).abs() < 1e-9 && (back[1] - 12.0).abs() < 1e-9);

        let mut bad = pts.clone();
        bad[2].point_in_grid[0] += 0.8;
        let fit = fit_grid(&bad, false).unwrap();
        let suspects: Vec<&str> = fit
            .control
            .iter()
            .filter(|c| c.suspect)
            .map(|c| c.point_id.as_str())
            .collect();
        assert_eq!(suspects, ["P2"], "{fit:?}");

        let rigid = fit_grid(&pts, true).unwrap();
        assert_eq!(rigid.transform.scale, 1.0);
        assert!(rigid.rigid && (rigid.transform.rotation_rad - TRUTH.rotation_rad).abs() < 2e-4);
    }

    #[test]
    fn two_points_fit_exactly_and_feet_are_refused() {
        let pts = [
            point("A", 0.0, 0.0, &TRUTH, [0.0; 2]),
            point("B", 30.0, 4.0, &TRUTH, [0.0; 2]),
        ];
        let fit = fit_grid(&pts, false).unwrap();
        assert!(fit.rms_m < 1e-6 && fit.control.iter().all(|c| c.left_out_residual_m.is_none()));
        let feet = GridTransform {
            scale: 1.0 / 0.3048,
            ..TRUTH
        };
        let pts = [
            point("A", 0.0, 0.0, &feet, [0.0; 2]),
            point("B", 30.0, 4.0, &feet, [0.0; 2]),
        ];
        assert!(matches!(
            fit_grid(&pts, false),
            Err(GridError::Scale { .. })
        ));
        assert_eq!(fit_grid(&pts[..1], false), Err(GridError::TooFew(1)));
    }
}
