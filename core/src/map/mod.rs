//! The map folder `timtam-map/1`: `map.json` plus, per level, the mosaic (8-bit PNG),
//! validity (8-bit PNG, 0/255) and weight (16-bit PNG) layers, each with a `.pgw` world
//! file so GIS tools place them, and per-tile PNGs for large levels. Files are staged
//! and moved into place with `map.json` last, so a failed build leaves the previous map
//! intact.

use crate::error::{FormatError, Location, Result};
use crate::grid::PixelRect;
use crate::mosaic::{BuiltMap, LevelMosaic};
use crate::params::Params;
use crate::raster::{Canvas, colour_bar};
use crate::survey::SkippedFrame;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

mod poses;
mod runs;

pub use poses::MapPose;
pub use runs::{AnchorCounts, Change, RegistrationCounts, RunEntry};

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

/// Writes a built map into `dir` as one transaction: every file (`map.json`, the
/// layers with their world files, tiles, and `extra` files such as
/// `reference_poses.csv`) is written into a staging folder beside `dir`, which then
/// replaces `dir` whole ([`crate::io::FolderTransaction`]). A build that fails, or is
/// killed, before that leaves the previous map as it was; files of the user's in `dir`
/// that are no part of a map are kept. `survey` is recorded as given.
pub fn write_map(
    dir: &Path,
    built: &mut BuiltMap,
    survey: &str,
    params: &Params,
    build_info: serde_json::Value,
    provenance: Option<crate::provenance::Provenance>,
    extra: &[(&str, &[u8])],
) -> Result<MapManifest> {
    write_map_of_runs(
        dir,
        built,
        survey,
        params,
        build_info,
        provenance,
        extra,
        &[],
        &[],
        None,
    )
}

/// [`write_map`] for a map of several runs (`map.json` gets `runs` and `changes`, and
/// each level a `change` layer), and with the survey-to-grid transform where the
/// survey has one.
#[allow(clippy::too_many_arguments)]
pub fn write_map_of_runs(
    dir: &Path,
    built: &mut BuiltMap,
    survey: &str,
    params: &Params,
    build_info: serde_json::Value,
    provenance: Option<crate::provenance::Provenance>,
    extra: &[(&str, &[u8])],
    runs: &[RunEntry],
    changes: &[Change],
    grid: Option<&crate::plan::GridFit>,
) -> Result<MapManifest> {
    let transaction = crate::io::FolderTransaction::begin(dir)?;
    let staging = transaction.path().to_path_buf();
    let previous = previous_manifest(transaction.target());
    let mut levels = Vec::new();
    let mut previews = Vec::new();
    for mosaic in built.levels.iter_mut().filter(|m| m.frames_added > 0) {
        let name = level_dir_name(&mosaic.level);
        crate::io::create_dir_all(&staging.join(&name))?;
        let layers = LayerPaths {
            mosaic: format!("{name}/mosaic.png"),
            validity: format!("{name}/validity.png"),
            weight: format!("{name}/weight.png"),
            change: (runs.len() > 1).then(|| format!("{name}/change.png")),
        };
        let preview = write_level_layers(mosaic, &staging, &layers)?;
        let (x_min, y_max) = mosaic.origin();
        let wf = world_file(mosaic.resolution_m, x_min, y_max);
        for p in [&layers.mosaic, &layers.validity, &layers.weight]
            .into_iter()
            .chain(layers.change.as_ref())
        {
            let pgw = p.replace(".png", ".pgw");
            crate::io::write_atomic(&staging.join(&pgw), wf.as_bytes())?;
        }
        previews.push((preview, staging.join(format!("{name}/weight_color.png"))));
        let bounds = mosaic.bounds;
        let tdir = format!("{name}/tiles");
        let tiles = if bounds.width > TILE_EXPORT_THRESHOLD_PX
            || bounds.height > TILE_EXPORT_THRESHOLD_PX
        {
            let count = write_level_tiles(mosaic, &staging.join(&tdir))?;
            Some(TileIndex {
                tile_px: mosaic.tiles.tile_px,
                dir: tdir,
                count,
            })
        } else {
            None
        };
        let relief = match mosaic.relief.as_deref() {
            Some(relief) if relief.estimated() > 0 => {
                let file = format!("{name}/relief.png");
                crate::imageio::save_png_u16(
                    &staging.join(&file),
                    relief.width as u32,
                    relief.height as u32,
                    &relief_grey_levels(relief),
                )?;
                let (rx, ry) = relief.origin();
                crate::io::write_atomic(
                    &staging.join(format!("{name}/relief.pgw")),
                    world_file(relief.cell_m, rx, ry).as_bytes(),
                )?;
                Some(ReliefLayer {
                    file,
                    step_m: RELIEF_STEP_M,
                    offset: RELIEF_OFFSET,
                    cell_m: relief.cell_m,
                    x_min: rx,
                    y_max: ry,
                    width: relief.width as u32,
                    height: relief.height as u32,
                })
            }
            _ => None,
        };
        levels.push(MapLevel {
            level: mosaic.level.clone(),
            resolution_m: mosaic.resolution_m,
            x_min,
            y_max,
            width: bounds.width,
            height: bounds.height,
            frames: mosaic.frames_added,
            layers,
            tiles,
            relief,
        });
    }
    {
        use rayon::prelude::*;
        previews
            .par_iter()
            .map(|(preview, path)| preview.save(path))
            .collect::<Result<Vec<()>>>()?;
    }
    for (name, bytes) in extra {
        crate::io::write_atomic(&staging.join(name), bytes)?;
    }
    let manifest = MapManifest {
        format: MAP_FORMAT.into(),
        survey: survey.to_string(),
        frames_used: built.frames_used,
        frames_skipped: built.skipped.clone(),
        params: params.clone(),
        levels,
        build: build_info,
        provenance,
        changes: (runs.len() > 1).then(|| changes.to_vec()),
        runs: runs.to_vec(),
        registrations: extra
            .iter()
            .any(|(name, _)| *name == REGISTRATIONS_FILE)
            .then(|| REGISTRATIONS_FILE.to_string()),
        grid: grid.cloned(),
        // The gate the previous map calibrated, where it holds for these parameters.
        gate: previous
            .as_ref()
            .and_then(|m| m.gate.clone())
            .filter(|gate| crate::gate::check(params, Some(gate)).is_ok()),
    };
    write_manifest(&staging.join("map.json"), &manifest)?;
    // What the previous map owned goes with it; anything else in the folder stays.
    let owned = previous.as_ref().map(owned_entries).unwrap_or_default();
    transaction
        .carry_over(|name| !owned.iter().any(|o| o == name) && !name.starts_with(".staging-"))?;
    transaction.commit()?;
    Ok(manifest)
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

/// Writes `manifest` to `path` (atomically).
fn write_manifest(path: &Path, manifest: &MapManifest) -> Result<()> {
    let json = serde_json::to_string_pretty(manifest).map_err(|e| {
        FormatError::invalid(
            Location::file(path),
            format!("cannot serialise the manifest: {e}"),
        )
    })? + "\n";
    crate::io::write_atomic(path, json.as_bytes())
}

/// The manifest of the map in `dir`, where it has a readable one.
fn previous_manifest(dir: &Path) -> Option<MapManifest> {
    let text = std::fs::read_to_string(dir.join("map.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// The top-level entries a map owns, by its manifest (the manifest, the reference
/// poses, the registrations, every level's folder).
fn owned_entries(manifest: &MapManifest) -> Vec<String> {
    let mut owned = vec!["map.json".to_string(), "reference_poses.csv".to_string()];
    owned.extend(manifest.registrations.clone());
    for level in &manifest.levels {
        for path in [
            &level.layers.mosaic,
            &level.layers.validity,
            &level.layers.weight,
        ] {
            if let Some(first) = Path::new(path).components().next() {
                owned.push(first.as_os_str().to_string_lossy().into_owned());
            }
        }
    }
    owned
}

/// Streams the three full-level PNGs, one tile row at a time.
/// Writes a level's layers band by band; returns the weights the preview shows
/// ([`WeightPreview`]), gathered from the same bands.
fn write_level_layers(
    mosaic: &mut LevelMosaic,
    root: &Path,
    layers: &LayerPaths,
) -> Result<WeightPreview> {
    let bounds = mosaic.bounds;
    let (w, h) = (bounds.width, bounds.height);
    let mut preview = WeightPreview::of(&bounds);
    let open = |rel: &str,
                depth: png::BitDepth|
     -> Result<png::StreamWriter<'static, std::io::BufWriter<std::fs::File>>> {
        let path = root.join(rel);
        let file = std::fs::File::create(&path).map_err(|e| FormatError::io(&path, e))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        let writer = enc
            .write_header()
            .map_err(|e| FormatError::io(&path, std::io::Error::other(e)))?;
        writer
            .into_stream_writer()
            .map_err(|e| FormatError::io(&path, std::io::Error::other(e)))
    };
    let io_err = |rel: &str, e: std::io::Error| FormatError::io(&root.join(rel), e);
    let mut m_out = open(&layers.mosaic, png::BitDepth::Eight)?;
    let mut v_out = open(&layers.validity, png::BitDepth::Eight)?;
    let mut w_out = open(&layers.weight, png::BitDepth::Sixteen)?;
    // The changed cells' columns, by cell row.
    let mut changed_rows: std::collections::BTreeMap<i64, Vec<i64>> = Default::default();
    for &(cx, cy) in mosaic.change.iter().flat_map(|c| c.cells.keys()) {
        changed_rows.entry(cy).or_default().push(cx);
    }
    let mut c_out = match &layers.change {
        Some(path) => Some((path.as_str(), open(path, png::BitDepth::Eight)?)),
        None => None,
    };
    let tp = mosaic.tiles.tile_px as i64;
    let mut q = bounds.q0;
    let q_end = bounds.q0 + h as i64;
    while q < q_end {
        let band_end = ((q.div_euclid(tp) + 1) * tp).min(q_end);
        let band = PixelRect {
            c0: bounds.c0,
            q0: q,
            width: w,
            height: (band_end - q) as u32,
        };
        let (m, v, wt) = mosaic
            .read_rect(band)
            .map_err(|e| io_err(&layers.mosaic, e))?;
        mosaic
            .tiles
            .after_frame()
            .map_err(|e| io_err(&layers.mosaic, e))?;
        // The three layers compress in parallel.
        let (m_done, (v_done, w_done)) = rayon::join(
            || m_out.write_all(&m),
            || {
                rayon::join(
                    || {
                        let v255: Vec<u8> =
                            v.iter().map(|&x| if x != 0 { 255 } else { 0 }).collect();
                        v_out.write_all(&v255)
                    },
                    || {
                        let be: Vec<u8> = wt.iter().flat_map(|x| x.to_be_bytes()).collect();
                        w_out.write_all(&be)
                    },
                )
            },
        );
        m_done.map_err(|e| io_err(&layers.mosaic, e))?;
        v_done.map_err(|e| io_err(&layers.validity, e))?;
        w_done.map_err(|e| io_err(&layers.weight, e))?;
        preview.add_band(&band, &v, &wt);
        if let Some((path, out)) = c_out.as_mut() {
            let mut rows = vec![0u8; w as usize * band.height as usize];
            if let Some(change) = &mosaic.change {
                let cp = change.cell_px.max(1) as i64;
                for (row, line) in rows.chunks_mut(w as usize).enumerate() {
                    let cy = (q + row as i64).div_euclid(cp);
                    for &cx in changed_rows.get(&cy).into_iter().flatten() {
                        let a = (cx * cp - bounds.c0).clamp(0, w as i64) as usize;
                        let b = ((cx + 1) * cp - bounds.c0).clamp(0, w as i64) as usize;
                        if let Some(span) = line.get_mut(a..b) {
                            span.fill(255);
                        }
                    }
                }
            }
            out.write_all(&rows).map_err(|e| io_err(path, e))?;
        }
        q = band_end;
    }
    if let Some((path, out)) = c_out {
        out.finish()
            .map_err(|e| io_err(path, std::io::Error::other(e)))?;
    }
    m_out
        .finish()
        .map_err(|e| io_err(&layers.mosaic, std::io::Error::other(e)))?;
    v_out
        .finish()
        .map_err(|e| io_err(&layers.validity, std::io::Error::other(e)))?;
    w_out
        .finish()
        .map_err(|e| io_err(&layers.weight, std::io::Error::other(e)))?;
    Ok(preview)
}

/// Per-tile PNGs (with world files) of a large level, into `staging_dir`. Tiles are
/// read a batch at a time and encoded and written in parallel.
fn write_level_tiles(mosaic: &mut LevelMosaic, staging_dir: &Path) -> Result<usize> {
    use rayon::prelude::*;
    const BATCH: usize = 32;
    let tp = mosaic.tiles.tile_px;
    let bounds = mosaic.bounds;
    for layer in ["mosaic", "validity", "weight"] {
        crate::io::create_dir_all(&staging_dir.join(layer))?;
    }
    let keys = mosaic.tiles.keys();
    // Each file is synced before its rename, so writing waits on the disk more than
    // on the processor: more writers than cores keep both busy.
    let writers = rayon::ThreadPoolBuilder::new()
        .num_threads(4 * rayon::current_num_threads().max(1))
        .build()
        .map_err(|e| FormatError::io(staging_dir, std::io::Error::other(e)))?;
    for batch in keys.chunks(BATCH) {
        let mut read = Vec::with_capacity(batch.len());
        for &(tx, ty) in batch {
            let rect = PixelRect {
                c0: tx * tp as i64,
                q0: ty * tp as i64,
                width: tp,
                height: tp,
            };
            let layers = mosaic
                .read_rect(rect)
                .map_err(|e| FormatError::io(staging_dir, e))?;
            mosaic
                .tiles
                .after_frame()
                .map_err(|e| FormatError::io(staging_dir, e))?;
            read.push(((tx, ty), rect, layers));
        }
        writers.install(|| {
            read.par_iter()
                .try_for_each(|((tx, ty), rect, (m, v, w))| -> Result<()> {
                    let (col, row) = (
                        tx - bounds.c0.div_euclid(tp as i64),
                        ty - bounds.q0.div_euclid(tp as i64),
                    );
                    let name = format!("{col}_{row}");
                    let x_min = rect.c0 as f64 * mosaic.resolution_m;
                    let y_max = -(rect.q0 as f64) * mosaic.resolution_m;
                    let wf = world_file(mosaic.resolution_m, x_min, y_max);
                    let v255: Vec<u8> = v.iter().map(|&x| if x != 0 { 255 } else { 0 }).collect();
                    for layer in ["mosaic", "validity", "weight"] {
                        let png_path = staging_dir.join(layer).join(format!("{name}.png"));
                        match layer {
                            "mosaic" => crate::imageio::save_png_u8(&png_path, tp, tp, m)?,
                            "validity" => crate::imageio::save_png_u8(&png_path, tp, tp, &v255)?,
                            _ => crate::imageio::save_png_u16(&png_path, tp, tp, w)?,
                        }
                        crate::io::write_atomic(&png_path.with_extension("pgw"), wf.as_bytes())?;
                    }
                    Ok(())
                })
        })?;
    }
    Ok(keys.len())
}

/// Largest side of the weight preview; larger levels are shown subsampled.
const PREVIEW_MAX_PX: u32 = 4096;

/// The weights a level's preview shows: every `step`th pixel of every `step`th row,
/// gathered band by band as the layers are written, so memory stays bounded for long
/// levels.
struct WeightPreview {
    bounds: PixelRect,
    step: u32,
    width: u32,
    height: u32,
    shown_w: Vec<u16>,
    shown_v: Vec<u8>,
}

impl WeightPreview {
    fn of(bounds: &PixelRect) -> WeightPreview {
        let step = bounds
            .width
            .max(bounds.height)
            .div_ceil(PREVIEW_MAX_PX)
            .max(1);
        let (width, height) = (bounds.width.div_ceil(step), bounds.height.div_ceil(step));
        let n = width as usize * height as usize;
        WeightPreview {
            bounds: *bounds,
            step,
            width,
            height,
            shown_w: Vec::with_capacity(n),
            shown_v: Vec::with_capacity(n),
        }
    }

    /// The shown pixels of `band` (whole rows of the level), whose validity and weight
    /// are `v` and `w`.
    fn add_band(&mut self, band: &PixelRect, v: &[u8], w: &[u16]) {
        let (bounds, step) = (self.bounds, self.step as usize);
        for row in band.q0..band.q0 + band.height as i64 {
            if (row - bounds.q0) % step as i64 != 0 {
                continue;
            }
            let base = ((row - band.q0) * bounds.width as i64) as usize;
            for col in (0..bounds.width as usize).step_by(step) {
                self.shown_w.push(w.get(base + col).copied().unwrap_or(0));
                self.shown_v.push(v.get(base + col).copied().unwrap_or(0));
            }
        }
    }

    /// The colour-mapped picture (black where invalid) with a legend, for people.
    fn save(&self, path: &Path) -> Result<()> {
        let (pw, ph, step) = (self.width, self.height, self.step);
        let (shown_w, shown_v) = (&self.shown_w, &self.shown_v);
        let top = weight_scale_max(shown_w, shown_v);
        let legend_width = pw.max(360);
        let scale = (legend_width as i64 / 400).clamp(1, 8);
        let mut canvas = Canvas::new(legend_width, ph + 30 * scale as u32, [0, 0, 0]);
        for (i, (&wt, &ok)) in shown_w.iter().zip(shown_v).enumerate() {
            if ok != 0 {
                let (x, y) = (i % pw as usize, i / pw as usize);
                canvas.set(
                    x as i64,
                    y as i64,
                    crate::colormap::viridis(wt as f64 / top),
                );
            }
        }
        let ticks: Vec<(f64, String)> = [0.0, 0.25, 0.5, 0.75, 1.0]
            .iter()
            .map(|t| (*t, format!("{:.0}", t * top)))
            .collect();
        let title = if step > 1 {
            format!("ACCORDANCE WEIGHT W (FRAMES IN AGREEMENT, {top:.0}+ AT THE TOP), 1:{step}")
        } else {
            format!("ACCORDANCE WEIGHT W (FRAMES IN AGREEMENT, {top:.0}+ AT THE TOP)")
        };
        let bar = colour_bar(legend_width, scale, &title, &ticks, &|t| {
            crate::colormap::viridis(t)
        });
        canvas.blit(&bar, 0, ph as i64);
        canvas.save_png(path)
    }
}

/// The weight shown at the top of the colour scale: the 99th percentile of valid weights.
pub fn weight_scale_max(w: &[u16], v: &[u8]) -> f64 {
    let mut hist = vec![0usize; 65536];
    let mut n = 0usize;
    for (&wt, &ok) in w.iter().zip(v) {
        if ok != 0 {
            hist[wt as usize] += 1;
            n += 1;
        }
    }
    let target = (n as f64 * 0.99) as usize;
    let mut acc = 0;
    for (value, count) in hist.iter().enumerate() {
        acc += count;
        if acc >= target && n > 0 {
            return (value as f64).max(1.0);
        }
    }
    1.0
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
