//! Writing a map folder: the levels' layers streamed band by band with their world
//! files, tiles for large levels, the weight preview, `map.json` last, all staged and
//! swapped in as one transaction ([`crate::io::FolderTransaction`]).

use super::{
    Change, LayerPaths, MAP_FORMAT, MapLevel, MapManifest, REGISTRATIONS_FILE, RELIEF_OFFSET,
    RELIEF_STEP_M, ReliefLayer, RunEntry, TILE_EXPORT_THRESHOLD_PX, TileIndex, level_dir_name,
    relief_grey_levels, world_file,
};
use crate::error::{FormatError, Location, Result};
use crate::grid::PixelRect;
use crate::mosaic::{BuiltMap, LevelMosaic};
use crate::params::Params;
use crate::raster::{Canvas, colour_bar};
use std::io::Write;
use std::path::Path;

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

/// Writes `manifest` to `path` (atomically).
pub(super) fn write_manifest(path: &Path, manifest: &MapManifest) -> Result<()> {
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

/// Streams the level's layer PNGs, one tile row at a time; returns the weights the
/// preview shows ([`WeightPreview`]), gathered from the same bands.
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
                    || w_out.write_all(&crate::imageio::big_endian(&wt)),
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
        // Each weight's colour once: a level has millions of pixels and a few hundred
        // weights.
        let highest = shown_w.iter().copied().max().unwrap_or(0) as usize;
        let colours: Vec<[u8; 3]> = (0..=highest)
            .map(|wt| crate::colormap::viridis(wt as f64 / top))
            .collect();
        let rows = shown_w
            .chunks(pw.max(1) as usize)
            .zip(shown_v.chunks(pw.max(1) as usize));
        for (y, (weights, seen)) in rows.enumerate() {
            for (x, (&wt, &ok)) in weights.iter().zip(seen).enumerate() {
                if ok != 0 {
                    canvas.set(x as i64, y as i64, colours[wt as usize]);
                }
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
