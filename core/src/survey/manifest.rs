//! `survey.json`: the survey's name and its cameras.

use crate::camera::{Camera, Intrinsics, Lens};
use crate::error::{FormatError, Location, Result};
use crate::geometry::Pose2;
use serde::Deserialize;
use serde_json::json;
use std::path::Path;

/// The manifest of a survey log.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Manifest {
    pub name: String,
    pub cameras: Vec<Camera>,
}

impl Manifest {
    pub fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.id == id)
    }
}

#[derive(Deserialize)]
struct RawManifest {
    format: String,
    #[serde(default)]
    name: String,
    cameras: Vec<RawCamera>,
}

#[derive(Deserialize)]
struct RawCamera {
    id: String,
    width: u32,
    height: u32,
    model: String,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    distortion: Vec<f64>,
    #[serde(default)]
    mount: RawMount,
    ceiling_distance_m: f64,
}

#[derive(Deserialize, Default)]
struct RawMount {
    x: f64,
    y: f64,
    theta: f64,
}

pub(crate) fn read(path: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse(path, &text)
}

pub(crate) fn parse(path: &Path, text: &str) -> Result<Manifest> {
    let raw: RawManifest = FormatError::parse_json(path, text)?;
    let field = |name: String| Location::field(path, None, name);
    if raw.format != super::SURVEY_FORMAT {
        return Err(FormatError::invalid(
            field("format".into()),
            format!(
                "expected `{}`, found `{}`",
                super::SURVEY_FORMAT,
                raw.format
            ),
        ));
    }
    if raw.cameras.is_empty() {
        return Err(FormatError::invalid(
            field("cameras".into()),
            "at least one camera is required",
        ));
    }
    let mut cameras: Vec<Camera> = Vec::new();
    for (i, c) in raw.cameras.into_iter().enumerate() {
        let at = |name: &str| field(format!("cameras[{i}].{name}"));
        if c.id.is_empty() {
            return Err(FormatError::invalid(
                at("id"),
                "camera id must not be empty",
            ));
        }
        if cameras.iter().any(|x| x.id == c.id) {
            return Err(FormatError::invalid(
                at("id"),
                format!("camera id `{}` appears twice", c.id),
            ));
        }
        // Bilinear sampling needs a 2 × 2 neighbourhood; the largest bound keeps the
        // pixel count of one frame (and its warp's offsets) well inside 32 bits.
        for (name, v) in [("width", c.width), ("height", c.height)] {
            if !(2..=16_384).contains(&v) {
                return Err(FormatError::invalid(
                    at(name),
                    format!("image {name} must be 2 to 16384 pixels, found {v}"),
                ));
            }
        }
        // Physical ranges, checked before anything is sized by them: a focal length of a
        // real lens in pixels, a principal point near the image, a mount on the
        // vehicle, a ceiling a camera can see.
        let (w, h) = (c.width as f64, c.height as f64);
        let checks: [(&str, f64, f64, f64, &str); 8] = [
            ("fx", c.fx, 1.0, 100_000.0, "px"),
            ("fy", c.fy, 1.0, 100_000.0, "px"),
            ("cx", c.cx, -w, 2.0 * w, "px"),
            ("cy", c.cy, -h, 2.0 * h, "px"),
            ("mount.x", c.mount.x, -50.0, 50.0, "m"),
            ("mount.y", c.mount.y, -50.0, 50.0, "m"),
            ("mount.theta", c.mount.theta, -10.0, 10.0, "rad"),
            ("ceiling_distance_m", c.ceiling_distance_m, 0.1, 50.0, "m"),
        ];
        for (name, v, lo, hi, unit) in checks {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(FormatError::invalid(
                    at(name),
                    format!("must be from {lo} to {hi} {unit}, found {}", shown(v)),
                ));
            }
        }
        if c.distortion
            .iter()
            .any(|v| !(v.is_finite() && v.abs() <= 1000.0))
        {
            return Err(FormatError::invalid(
                at("distortion"),
                "coefficients must be finite, at most 1000 in magnitude",
            ));
        }
        let lens = match c.model.as_str() {
            "pinhole" => Lens::Pinhole(pad(&c.distortion, || at("distortion"))?),
            "fisheye" => Lens::Fisheye(pad(&c.distortion, || at("distortion"))?),
            other => {
                return Err(FormatError::invalid(
                    at("model"),
                    format!("expected `pinhole` or `fisheye`, found `{other}`"),
                ));
            }
        };
        cameras.push(Camera {
            id: c.id,
            intrinsics: Intrinsics::new(c.width, c.height, c.fx, c.fy, c.cx, c.cy, lens),
            vehicle_from_camera: Pose2::new(c.mount.x, c.mount.y, c.mount.theta),
            ceiling_distance_m: c.ceiling_distance_m,
        });
    }
    Ok(Manifest {
        name: raw.name,
        cameras,
    })
}

fn pad<const N: usize>(values: &[f64], at: impl Fn() -> Location) -> Result<[f64; N]> {
    if values.len() > N {
        return Err(FormatError::invalid(
            at(),
            format!("expected at most {N} coefficients, found {}", values.len()),
        ));
    }
    let mut out = [0.0; N];
    out[..values.len()].copy_from_slice(values);
    Ok(out)
}

/// The manifest as `survey.json` content.
pub fn manifest_to_json(manifest: &Manifest) -> serde_json::Value {
    let cameras: Vec<serde_json::Value> = manifest
        .cameras
        .iter()
        .map(|c| {
            let k = &c.intrinsics;
            json!({
                "id": c.id,
                "width": k.width, "height": k.height,
                "model": k.lens.model_name(),
                "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "distortion": k.lens.coefficients(),
                "mount": {"x": c.vehicle_from_camera.x, "y": c.vehicle_from_camera.y, "theta": c.vehicle_from_camera.theta},
                "ceiling_distance_m": c.ceiling_distance_m,
            })
        })
        .collect();
    json!({"format": super::SURVEY_FORMAT, "name": manifest.name, "cameras": cameras})
}

/// A number for a message: short, whatever its size.
fn shown(v: f64) -> String {
    if v.is_finite() && v.abs() < 1e6 {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"{"format": "timtam-survey/1", "name": "n", "cameras": [
        {"id": "cam_m", "width": 640, "height": 480, "model": "pinhole",
         "fx": 300.0, "fy": 300.0, "cx": 320.0, "cy": 240.0,
         "distortion": [-0.2, 0.05], "mount": {"x": 0.0, "y": 0.0, "theta": 0.0},
         "ceiling_distance_m": 2.5}]}"#;

    #[test]
    fn parses_and_pads() {
        let m = parse(Path::new("survey.json"), GOOD).unwrap();
        assert_eq!(
            m.cameras[0].intrinsics.lens,
            Lens::Pinhole([-0.2, 0.05, 0.0, 0.0, 0.0])
        );
        let back = parse(Path::new("s"), &manifest_to_json(&m).to_string()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn errors_name_the_field() {
        let bad = GOOD.replace("\"pinhole\"", "\"kannala\"");
        let e = parse(Path::new("survey.json"), &bad)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "survey.json: `cameras[0].model`: expected `pinhole` or `fisheye`, found `kannala`"
        );
        let bad = GOOD.replace("\"fx\": 300.0,", "");
        let e = parse(Path::new("survey.json"), &bad)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("survey.json:5: `cameras[0]`: missing field `fx`"),
            "{e}"
        );
        for (from, to, field) in [
            ("\"width\": 640", "\"width\": 1", "width"),
            ("\"height\": 480", "\"height\": 0", "height"),
            ("\"width\": 640", "\"width\": 100000", "width"),
        ] {
            let e = parse(Path::new("survey.json"), &GOOD.replace(from, to))
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!(
                    "survey.json: `cameras[0].{field}`: image {field} must be 2 to 16384"
                )),
                "{e}"
            );
        }
        for (from, to, field) in [
            ("\"fx\": 300.0", "\"fx\": 1e308", "fx"),
            ("\"cx\": 320.0", "\"cx\": -5000", "cx"),
            ("\"x\": 0.0", "\"x\": 1e15", "mount.x"),
            (
                "\"ceiling_distance_m\": 2.5",
                "\"ceiling_distance_m\": 1e6",
                "ceiling_distance_m",
            ),
            (
                "\"ceiling_distance_m\": 2.5",
                "\"ceiling_distance_m\": 0",
                "ceiling_distance_m",
            ),
        ] {
            let e = parse(Path::new("survey.json"), &GOOD.replace(from, to))
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!("survey.json: `cameras[0].{field}`: must be from")),
                "{e}"
            );
            assert!(e.len() < 120, "{e}");
        }
        let bad = GOOD.replace("timtam-survey/1", "timtam-survey/9");
        assert!(
            parse(Path::new("s"), &bad)
                .unwrap_err()
                .to_string()
                .contains("`format`")
        );
    }
}
