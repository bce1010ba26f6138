//! The map folder `timtam-map/1`: `map.json` plus, per level, the mosaic (8-bit PNG),
//! validity (8-bit PNG, 0/255) and weight (16-bit PNG) layers, each with a `.pgw` world
//! file so GIS tools place them, and per-tile PNGs for large levels. This module holds
//! the manifest and [`Map`], a map read back; `write` writes one, staged and moved
//! into place with `map.json` last, so a failed build leaves the previous map intact.

use crate::error::{FormatError, Location, Result};
use crate::params::Params;
use crate::survey::SkippedFrame;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

mod poses;
mod runs;
mod write;

pub use poses::MapPose;
pub use runs::{AnchorCounts, Change, RegistrationCounts, RunEntry};
use write::write_manifest;
pub use write::{weight_scale_max, write_map, write_map_of_runs};

pub const MAP_FORMAT: &str = "timtam-map/1";

/// Levels wider or taller than this many pixels also get per-tile PNGs.
pub const TILE_EXPORT_THRESHOLD_PX: u32 = 8192;

/// Paths of one level's layers, relative to the map folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerPaths {
    pub mosaic: String,
    pub validity: String,
    pub weight: String,
    /// Maps of several runs: where a later run found the ceiling changed (8-bit PNG,
    /// 0 unchanged, 255 changed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change: Option<String>,
}

/// Per-tile exports of a large level.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileIndex {
    pub tile_px: u32,
    /// Folder holding `mosaic/`, `validity/`, `weight/` with `<col>_<row>.png` files,
    /// tile `(col, row)` starting at pixel `(col * tile_px, row * tile_px)` of the level.
    pub dir: String,
    pub count: usize,
}

/// One level of `map.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapLevel {
    pub level: Option<String>,
    pub resolution_m: f64,
    /// World x of the left edge of column 0.
    pub x_min: f64,
    /// World y of the top edge of row 0.
    pub y_max: f64,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub layers: LayerPaths,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tiles: Option<TileIndex>,
    /// The back's relief the frames were projected onto (spec §4.3.1), where the
    /// build estimated it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relief: Option<ReliefLayer>,
}

/// A level's `relief` layer: a 16-bit PNG of the back's height over the nominal plane,
/// `(value - offset) * step_m` metres, 0 where not estimated, on square cells of
/// `cell_m` (its world file places it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReliefLayer {
    pub file: String,
    /// Metres a grey level (0.1 mm).
    pub step_m: f64,
    /// The grey level of the nominal plane (32768).
    pub offset: u16,
    pub cell_m: f64,
    /// World x of the left edge of column 0 and y of the top edge of row 0.
    pub x_min: f64,
    pub y_max: f64,
    pub width: u32,
    pub height: u32,
}

/// The relief layer's height step, metres a grey level.
pub const RELIEF_STEP_M: f64 = 0.000_1;
/// The relief layer's grey level of the nominal plane.
pub const RELIEF_OFFSET: u16 = 32768;

/// A relief's heights as the layer's grey levels (0: not estimated).
pub fn relief_grey_levels(relief: &crate::relief::Relief) -> Vec<u16> {
    relief
        .heights_m
        .iter()
        .map(|&z| {
            if z.is_finite() {
                (z as f64 / RELIEF_STEP_M + RELIEF_OFFSET as f64)
                    .round()
                    .clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

/// The file a build's registrations are remembered in (`registrations` in `map.json`,
/// written by [`crate::register::store`]).
pub const REGISTRATIONS_FILE: &str = "registrations.bin";

/// `map.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapManifest {
    pub format: String,
    pub survey: String,
    pub frames_used: usize,
    pub frames_skipped: Vec<SkippedFrame>,
    pub params: Params,
    pub levels: Vec<MapLevel>,
    /// Extra facts about the build (alignment, anchors, timings).
    #[serde(default)]
    pub build: serde_json::Value,
    /// What the map was built from (absent in maps written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::provenance::Provenance>,
    /// Maps of several runs: one entry per run, in the order given.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub runs: Vec<RunEntry>,
    /// Maps of several runs: where a later run found the ceiling changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub changes: Option<Vec<Change>>,
    /// The file the build's registrations are remembered in (spec §4.2, v3;
    /// [`crate::register::store`]), which a rebuild into this folder reuses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub registrations: Option<String>,
    /// The survey-to-grid transform fitted through the survey's `control.csv` (spec
    /// §4.9, v3); absent: the grid is the survey's own frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<crate::plan::GridFit>,
    /// The map's calibration of the refinement's gate on its own ceiling
    /// (`timtam calibrate`; [`crate::gate`]); absent: refinements use the shipped model.
    /// A rebuild into the same folder keeps it where the parameters it was calibrated
    /// with are unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<crate::gate::GateCalibration>,
}

/// A world file: pixel size and the world position of the upper-left pixel's centre.
/// Each number is written as the shortest decimal that reads back to it, after
/// rounding to a nanometre: the sum `x_min + resolution / 2` carries binary noise
/// (`-1.8350000000000002`) that no survey means.
pub fn world_file(resolution_m: f64, x_min: f64, y_max: f64) -> String {
    format!(
        "{}\n0\n0\n{}\n{}\n{}\n",
        clean_decimal(resolution_m),
        clean_decimal(-resolution_m),
        clean_decimal(x_min + resolution_m / 2.0),
        clean_decimal(y_max - resolution_m / 2.0)
    )
}

/// `v` rounded to a nanometre (values beyond ±1e6 km are left alone), so that its
/// shortest decimal form has no binary noise.
fn clean_decimal(v: f64) -> f64 {
    let scaled = v * 1e9;
    if scaled.is_finite() && scaled.abs() < 1e18 {
        let rounded = scaled.round() / 1e9;
        if rounded == 0.0 { 0.0 } else { rounded }
    } else {
        v
    }
}

/// The folder a level's layers are written in.
pub(crate) fn level_dir_name(level: &Option<String>) -> String {
    match level {
        Some(name) => {
            let safe: String = name
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            if safe.is_empty() {
                "level".into()
            } else {
                safe
            }
        }
        None => "default".into(),
    }
}

impl Map {
    /// Records `gate` in `map.json` (replaced in one rename) and in `self`.
    pub fn set_gate(&mut self, gate: Option<crate::gate::GateCalibration>) -> Result<()> {
        let mut manifest = self.manifest.clone();
        manifest.gate = gate;
        write_manifest(&self.dir.join("map.json"), &manifest)?;
        self.manifest = manifest;
        Ok(())
    }
}

/// A map read back: its manifest and folder.
#[derive(Clone, Debug)]
pub struct Map {
    pub dir: PathBuf,
    pub manifest: MapManifest,
}

/// One level's layers in memory.
#[derive(Clone, Debug)]
pub struct LevelLayers {
    pub width: u32,
    pub height: u32,
    pub m: Vec<u8>,
    pub v: Vec<u8>,
    pub w: Vec<u16>,
}

impl Map {
    pub fn load(dir: &Path) -> Result<Map> {
        let path = dir.join("map.json");
        let text = std::fs::read_to_string(&path).map_err(|e| FormatError::io(&path, e))?;
        let manifest: MapManifest = FormatError::parse_json(&path, &text)?;
        if manifest.format != MAP_FORMAT {
            return Err(FormatError::invalid(
                Location::field(&path, None, "format"),
                format!("expected `{MAP_FORMAT}`, found `{}`", manifest.format),
            ));
        }
        // The parameters it was built with, in range (a refinement reads them).
        manifest.params.validate().map_err(|(field, message)| {
            FormatError::invalid(
                Location::field(&path, None, format!("params.{field}")),
                message,
            )
        })?;
        // Every file it names stays inside the map folder.
        for (i, level) in manifest.levels.iter().enumerate() {
            let tiles = level.tiles.as_ref().map(|t| ("tiles.dir", &t.dir));
            let relief = level.relief.as_ref().map(|r| ("relief.file", &r.file));
            for (key, rel) in [
                ("layers.mosaic", &level.layers.mosaic),
                ("layers.validity", &level.layers.validity),
                ("layers.weight", &level.layers.weight),
            ]
            .into_iter()
            .chain(tiles)
            .chain(relief)
            {
                crate::io::contained(rel).map_err(|why| {
                    FormatError::invalid(
                        Location::field(&path, None, format!("levels[{i}].{key}")),
                        why,
                    )
                })?;
            }
        }
        Ok(Map {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// Reads a level's three layers. Each file's size is read from its header and
    /// checked against `map.json` before its pixels are decoded, so a layer cannot ask
    /// for more memory than the level it belongs to (itself within the parameters'
    /// `max_level_pixels`).
    pub fn read_layers(&self, level: &MapLevel) -> Result<LevelLayers> {
        let m = self
            .decode_layer(level, &level.layers.mosaic)?
            .to_luma8()
            .into_raw();
        let v = self.read_validity(level)?;
        let w = self
            .decode_layer(level, &level.layers.weight)?
            .to_luma16()
            .into_raw();
        Ok(LevelLayers {
            width: level.width,
            height: level.height,
            m,
            v,
            w,
        })
    }

    /// The relief of each of `levels` (a survey's, in its order: what the mosaic build
    /// and the gate's calibration take), `None` where the map has no such level or no
    /// relief on it.
    pub fn relief_by_level(
        &self,
        levels: &[Option<String>],
    ) -> Result<Vec<Option<crate::relief::Relief>>> {
        levels
            .iter()
            .map(
                |level| match self.manifest.levels.iter().find(|l| &l.level == level) {
                    Some(l) => self.read_relief(l),
                    None => Ok(None),
                },
            )
            .collect()
    }

    /// A level's relief layer, where it has one: its size checked against `map.json`
    /// (and bounded by the level's) before its pixels are decoded, its cell and world
    /// place as `map.json` says.
    pub fn read_relief(&self, level: &MapLevel) -> Result<Option<crate::relief::Relief>> {
        let Some(layer) = &level.relief else {
            return Ok(None);
        };
        let at = |field: &str| Location::field(self.dir.join("map.json"), None, field.to_string());
        let cells = layer.width as u64 * layer.height as u64;
        if !(layer.cell_m.is_finite()
            && layer.cell_m > 0.0
            && layer.step_m.is_finite()
            && layer.step_m > 0.0)
            || cells == 0
            || cells > level.width as u64 * level.height as u64
        {
            return Err(FormatError::invalid(
                at("levels.relief"),
                format!(
                    "a relief of {}x{} cells of {} m with steps of {} m does not fit its level",
                    layer.width, layer.height, layer.cell_m, layer.step_m
                ),
            ));
        }
        let path = self.dir.join(&layer.file);
        let size = image::image_dimensions(&path)
            .map_err(|e| FormatError::invalid(Location::file(&path), e.to_string()))?;
        if size != (layer.width, layer.height) {
            return Err(FormatError::invalid(
                Location::file(&path),
                format!(
                    "is {}x{}, map.json says {}x{}",
                    size.0, size.1, layer.width, layer.height
                ),
            ));
        }
        let (w, h, grey) = crate::imageio::load_png_u16(&path)?;
        if (w, h) != (layer.width, layer.height) {
            return Err(FormatError::invalid(
                Location::file(&path),
                format!("is {w}x{h}, map.json says {}x{}", layer.width, layer.height),
            ));
        }
        Ok(Some(crate::relief::Relief {
            cell_m: layer.cell_m,
            c0: (layer.x_min / layer.cell_m).round() as i64,
            q0: (-layer.y_max / layer.cell_m).round() as i64,
            width: w as usize,
            height: h as usize,
            heights_m: grey
                .iter()
                .map(|&g| {
                    if g == 0 {
                        f32::NAN
                    } else {
                        ((g as f64 - layer.offset as f64) * layer.step_m) as f32
                    }
                })
                .collect(),
        }))
    }

    /// A level's validity layer alone (0 or 1 a pixel), checked as [`Self::read_layers`]
    /// checks it.
    pub fn read_validity(&self, level: &MapLevel) -> Result<Vec<u8>> {
        let v = self.decode_layer(level, &level.layers.validity)?.to_luma8();
        Ok(v.iter().map(|&x| (x != 0) as u8).collect())
    }

    /// One layer file of `level` (`rel` below the map folder), its size checked against
    /// `map.json` and its decoding bounded by the level's size.
    fn decode_layer(&self, level: &MapLevel, rel: &str) -> Result<image::DynamicImage> {
        let pixels = level.width as u64 * level.height as u64;
        if pixels > self.manifest.params.mosaic.max_level_pixels {
            return Err(FormatError::invalid(
                Location::field(self.dir.join("map.json"), None, "levels.width"),
                format!(
                    "the level is {}x{} pixels, over mosaic.max_level_pixels ({})",
                    level.width, level.height, self.manifest.params.mosaic.max_level_pixels
                ),
            ));
        }
        let open = |rel: &str| -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>> {
            let path = self.dir.join(rel);
            let reader = image::ImageReader::open(&path)
                .map_err(|e| FormatError::io(&path, e))?
                .with_guessed_format()
                .map_err(|e| FormatError::io(&path, e))?;
            let (w, h) = image::ImageReader::open(&path)
                .and_then(|r| r.with_guessed_format())
                .map_err(|e| FormatError::io(&path, e))?
                .into_dimensions()
                .map_err(|e| FormatError::invalid(Location::file(&path), e.to_string()))?;
            if (w, h) != (level.width, level.height) {
                return Err(FormatError::invalid(
                    Location::file(&path),
                    format!(
                        "the layer is {w}x{h}, map.json says its level is {}x{}",
                        level.width, level.height
                    ),
                ));
            }
            let mut reader = reader;
            let mut limits = image::Limits::default();
            // Room for a 16-bit RGBA layer of the level's size, and no more.
            limits.max_alloc = Some(pixels.saturating_mul(8).max(1 << 20));
            reader.limits(limits);
            Ok(reader)
        };
        open(rel)?
            .decode()
            .map_err(|e| FormatError::invalid(Location::file(self.dir.join(rel)), e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_files_carry_no_binary_noise() {
        // -1.84 + 0.005 is -1.8350000000000002 in binary arithmetic.
        assert_eq!(-1.84 + 0.01 / 2.0, -1.8350000000000002);
        assert_eq!(
            world_file(0.01, -1.84, 7.3),
            "0.01\n0\n0\n-0.01\n-1.835\n7.295\n"
        );
        for (x, y) in [(-3.17, 12.09), (1234.56, -0.07), (0.0, 0.0)] {
            let text = world_file(0.02, x, y);
            let v: Vec<f64> = text.lines().map(|l| l.parse().unwrap()).collect();
            assert!((v[4] - (x + 0.01)).abs() < 1e-9 && (v[5] - (y - 0.01)).abs() < 1e-9);
            assert!(text.lines().all(|l| l.len() < 12), "{text}");
        }
        assert_eq!(clean_decimal(-0.0), 0.0);
        assert!(clean_decimal(f64::NAN).is_nan());
    }
}
