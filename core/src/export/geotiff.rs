//! GeoTIFF layers for GIS: a map level's mosaic (8-bit) and weight (16-bit), and its
//! relief where it has one (float32 metres, `relief.tif`), as georeferenced TIFFs in the mine's local engineering CRS (metres, north up), with
//! nodata 0 and the validity as the internal mask GDAL reads. Written row by row from
//! the map's PNG layers (the whole level is never in memory), deflate-compressed in
//! strips; classic TIFF, so a layer's compressed data must stay under 4 GiB.
//!
//! The convention, the same in every layer: a pixel is mapped where the mask is set.
//! Unmapped pixels are 0 (nodata); a mapped mosaic pixel of grey 0 is written as 1, so
//! that 0 means "unmapped" to tools that read nodata and not the mask.

use crate::error::{FormatError, Location, Result};
use std::io::{BufReader, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The CRS's name, as GDAL reports it (`LOCAL_CS["…"]`).
pub const CRS_NAME: &str = "timtam local mine grid (metres, north up)";

/// The CRS's name in the mine grid that `control.csv` fixes (`--grid`).
pub const GRID_CRS_NAME: &str = "mine grid (easting, northing; metres) through control.csv";

/// Rows per compressed strip.
const ROWS_PER_STRIP: u32 = 16;

/// Where a level's layers are, as `map.json` lists them, and its grid.
pub struct LevelPngs<'a> {
    pub mosaic_png: &'a Path,
    pub validity_png: &'a Path,
    pub weight_png: &'a Path,
    pub resolution_m: f64,
    /// World position of the upper-left pixel's upper-left corner.
    pub x_min: f64,
    pub y_max: f64,
    /// Written in the mine grid through this transform (a rotated geotransform, with a
    /// `.tfw` world file beside each layer) instead of the survey's frame.
    pub grid: Option<crate::plan::GridTransform>,
}

impl LevelPngs<'_> {
    /// The geotransform from raster space (column, row; pixel corners) to the CRS:
    /// `[a, b, c, d, e, f]` with `X = a col + b row + c`, `Y = d col + e row + f`.
    pub fn geotransform(&self) -> [f64; 6] {
        let r = self.resolution_m;
        match &self.grid {
            None => [r, 0.0, self.x_min, 0.0, -r, self.y_max],
            Some(t) => {
                let [a, b, c, d, e, f] = t.affine();
                [
                    a * r,
                    -b * r,
                    a * self.x_min + b * self.y_max + c,
                    d * r,
                    -e * r,
                    d * self.x_min + e * self.y_max + f,
                ]
            }
        }
    }

    /// The layer's world file (`A, D, B, E, C, F`, C and F at the upper-left pixel's
    /// centre), in the CRS its GeoTIFF is in.
    pub fn world_file(&self) -> String {
        let [a, b, c, d, e, f] = self.geotransform();
        format!(
            "{a}\n{d}\n{b}\n{e}\n{}\n{}\n",
            c + 0.5 * a + 0.5 * b,
            f + 0.5 * d + 0.5 * e
        )
    }
}

/// Writes every level of `map` into `out` (`LEVEL/mosaic.tif`, `LEVEL/weight.tif`,
/// the level folders named as in the map); the paths written. `progress(done, total)`
/// counts rows written over all layers.
pub fn write_map(
    map: &crate::map::Map,
    out: &Path,
    grid: Option<&crate::plan::GridTransform>,
    progress: &dyn Fn(u64, u64),
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let total: u64 = map
        .manifest
        .levels
        .iter()
        .map(|l| 2 * u64::from(l.height))
        .sum();
    let mut done = 0u64;
    for level in &map.manifest.levels {
        let pngs = LevelPngs {
            mosaic_png: &map.dir.join(&level.layers.mosaic),
            validity_png: &map.dir.join(&level.layers.validity),
            weight_png: &map.dir.join(&level.layers.weight),
            resolution_m: level.resolution_m,
            x_min: level.x_min,
            y_max: level.y_max,
            grid: grid.copied(),
        };
        let dir = out.join(crate::map::level_dir_name(&level.level));
        let rows = &|n: u64| progress(done + n, total);
        written.extend(write_level(&pngs, &dir, rows)?);
        done += 2 * u64::from(level.height);
        if let Some(relief) = map.read_relief(level)? {
            let (x_min, y_max) = relief.origin();
            let place = LevelPngs {
                resolution_m: relief.cell_m,
                x_min,
                y_max,
                ..pngs
            };
            let tif = dir.join("relief.tif");
            write_relief(&relief, &place, &tif)?;
            if place.grid.is_some() {
                crate::io::write_atomic(&tif.with_extension("tfw"), place.world_file().as_bytes())?;
            }
            written.push(tif);
        }
    }
    Ok(written)
}

/// Writes `mosaic.tif` and `weight.tif` for one level into `out_dir` (each atomically),
/// and returns their paths; `rows(n)` says how many of its layers' rows are written.
pub fn write_level(level: &LevelPngs, out_dir: &Path, rows: &dyn Fn(u64)) -> Result<[PathBuf; 2]> {
    crate::io::create_dir_all(out_dir)?;
    let mosaic = out_dir.join("mosaic.tif");
    let weight = out_dir.join("weight.tif");
    let height = u64::from(write_layer(level, Layer::Mosaic, &mosaic, rows)?);
    write_layer(level, Layer::Weight, &weight, &|n| rows(height + n))?;
    if level.grid.is_some() {
        let world_file = level.world_file();
        for tif in [&mosaic, &weight] {
            crate::io::write_atomic(&tif.with_extension("tfw"), world_file.as_bytes())?;
        }
    }
    Ok([mosaic, weight])
}

#[derive(Clone, Copy, PartialEq)]
enum Layer {
    Mosaic,
    Weight,
}

/// One PNG read a row at a time.
struct Rows {
    path: PathBuf,
    reader: png::Reader<BufReader<std::fs::File>>,
    width: u32,
    height: u32,
    sixteen: bool,
}

impl Rows {
    fn open(path: &Path) -> Result<Rows> {
        let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
        let mut decoder = png::Decoder::new(BufReader::new(file));
        decoder.set_transformations(png::Transformations::IDENTITY);
        let reader = decoder
            .read_info()
            .map_err(|e| FormatError::invalid(Location::file(path), e.to_string()))?;
        let info = reader.info();
        if info.color_type != png::ColorType::Grayscale {
            return Err(FormatError::invalid(
                Location::file(path),
                "a map layer must be a grey PNG",
            ));
        }
        let (width, height) = (info.width, info.height);
        let sixteen = info.bit_depth == png::BitDepth::Sixteen;
        Ok(Rows {
            path: path.to_path_buf(),
            reader,
            width,
            height,
            sixteen,
        })
    }

    /// The next row's values (16-bit PNG rows are big-endian).
    fn next(&mut self, out: &mut Vec<u16>) -> Result<()> {
        let row = self
            .reader
            .next_row()
            .map_err(|e| FormatError::invalid(Location::file(&self.path), e.to_string()))?
            .ok_or_else(|| FormatError::invalid(Location::file(&self.path), "too few rows"))?;
        let data = row.data();
        out.clear();
        if self.sixteen {
            out.extend(
                data.chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]])),
            );
        } else {
            out.extend(data.iter().map(|&b| u16::from(b)));
        }
        if out.len() != self.width as usize {
            return Err(FormatError::invalid(
                Location::file(&self.path),
                "a row of the wrong width",
            ));
        }
        Ok(())
    }
}

/// Writes one layer; the rows it has.
fn write_layer(
    level: &LevelPngs,
    layer: Layer,
    path: &Path,
    rows_done: &dyn Fn(u64),
) -> Result<u32> {
    let mut values = Rows::open(match layer {
        Layer::Mosaic => level.mosaic_png,
        Layer::Weight => level.weight_png,
    })?;
    let mut validity = Rows::open(level.validity_png)?;
    if (values.width, values.height) != (validity.width, validity.height) {
        return Err(FormatError::invalid(
            Location::file(level.validity_png),
            format!(
                "validity is {}x{}, the layer {}x{}",
                validity.width, validity.height, values.width, values.height
            ),
        ));
    }
    let (w, h) = (values.width, values.height);
    let bytes_per_sample = if layer == Layer::Weight { 2 } else { 1 };
    let tmp = path.with_extension("tif.partial");
    let io = |e: std::io::Error| FormatError::io(path, e);
    let file = std::fs::File::create(&tmp).map_err(|e| FormatError::io(&tmp, e))?;
    let mut out = std::io::BufWriter::new(file);
    // Header; the first IFD's offset is filled in at the end.
    out.write_all(b"II*\0\0\0\0\0").map_err(io)?;
    let mut offset: u64 = 8;
    let (mut image_strips, mut mask_data): (Vec<(u64, u32)>, Vec<Vec<u8>>) = (vec![], vec![]);
    let (mut row_values, mut row_valid) = (Vec::new(), Vec::new());
    let mask_row_bytes = w.div_ceil(8) as usize;
    let mut y = 0;
    while y < h {
        let rows = ROWS_PER_STRIP.min(h - y);
        let mut strip = Vec::with_capacity((w * rows) as usize * bytes_per_sample);
        let mut mask = vec![0u8; mask_row_bytes * rows as usize];
        for r in 0..rows as usize {
            values.next(&mut row_values)?;
            validity.next(&mut row_valid)?;
            for (x, (&v, &ok)) in row_values.iter().zip(&row_valid).enumerate() {
                let value = match (ok != 0, layer) {
                    (false, _) => 0,
                    (true, Layer::Mosaic) => v.max(1),
                    (true, Layer::Weight) => v,
                };
                if layer == Layer::Weight {
                    strip.extend_from_slice(&value.to_le_bytes());
                } else {
                    strip.push(value as u8);
                }
                if ok != 0 {
                    mask[r * mask_row_bytes + x / 8] |= 0x80 >> (x % 8);
                }
            }
        }
        let compressed = miniz_oxide::deflate::compress_to_vec_zlib(&strip, 6);
        out.write_all(&compressed).map_err(io)?;
        image_strips.push((offset, compressed.len() as u32));
        offset += compressed.len() as u64;
        mask_data.push(miniz_oxide::deflate::compress_to_vec_zlib(&mask, 6));
        y += rows;
        rows_done(u64::from(y));
    }
    let mut mask_strips = Vec::new();
    for data in &mask_data {
        out.write_all(data).map_err(io)?;
        mask_strips.push((offset, data.len() as u32));
        offset += data.len() as u64;
    }
    drop(mask_data);
    if offset > u64::from(u32::MAX) / 2 {
        return Err(FormatError::invalid(
            Location::file(path),
            "the layer is too large for a classic TIFF (over 2 GiB compressed)",
        ));
    }
    let bits = 8 * bytes_per_sample as u16;
    let image = image_ifd(level, w, h, bits, &image_strips, Samples::Unsigned);
    let mask = mask_ifd(w, h, &mask_strips);
    // IFDs on a word boundary.
    if offset % 2 == 1 {
        out.write_all(&[0]).map_err(io)?;
        offset += 1;
    }
    let image_at = offset as u32;
    let image_bytes = image.encode(image_at, None);
    let mask_at = image_at + image_bytes.len() as u32;
    let image_bytes = image.encode(image_at, Some(mask_at));
    out.write_all(&image_bytes).map_err(io)?;
    out.write_all(&mask.encode(mask_at, None)).map_err(io)?;
    out.seek(SeekFrom::Start(4)).map_err(io)?;
    out.write_all(&image_at.to_le_bytes()).map_err(io)?;
    let file = out.into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(h)
}

/// Writes a level's relief as a float32 GeoTIFF of heights in metres (nodata
/// [`RELIEF_NODATA`] where not estimated), placed by `place` (its resolution the
/// relief's cell), atomically.
pub fn write_relief(relief: &crate::relief::Relief, place: &LevelPngs, path: &Path) -> Result<()> {
    let (w, h) = (relief.width as u32, relief.height as u32);
    let mut bytes: Vec<u8> = b"II*\0\0\0\0\0".to_vec();
    let mut strips = Vec::new();
    for first in (0..h).step_by(ROWS_PER_STRIP as usize) {
        let rows = ROWS_PER_STRIP.min(h - first);
        let mut strip = Vec::with_capacity((w * rows) as usize * 4);
        for row in first..first + rows {
            let at = row as usize * relief.width;
            for &z in &relief.heights_m[at..at + relief.width] {
                let v = if z.is_finite() { z } else { RELIEF_NODATA };
                strip.extend_from_slice(&v.to_le_bytes());
            }
        }
        let compressed = miniz_oxide::deflate::compress_to_vec_zlib(&strip, 6);
        strips.push((bytes.len() as u64, compressed.len() as u32));
        bytes.extend_from_slice(&compressed);
    }
    if bytes.len() % 2 == 1 {
        bytes.push(0);
    }
    if bytes.len() as u64 > u64::from(u32::MAX) / 2 {
        return Err(FormatError::invalid(
            Location::file(path),
            "the relief is too large for a classic TIFF",
        ));
    }
    let at = bytes.len() as u32;
    let ifd = image_ifd(place, w, h, 32, &strips, Samples::Float);
    bytes.extend_from_slice(&ifd.encode(at, None));
    bytes[4..8].copy_from_slice(&at.to_le_bytes());
    crate::io::write_atomic(path, &bytes)
}

/// A TIFF field's values.
enum Values {
    Short(Vec<u16>),
    Long(Vec<u32>),
    Double(Vec<f64>),
    Ascii(String),
}

impl Values {
    fn kind_and_count(&self) -> (u16, u32) {
        match self {
            Values::Short(v) => (3, v.len() as u32),
            Values::Long(v) => (4, v.len() as u32),
            Values::Double(v) => (12, v.len() as u32),
            Values::Ascii(s) => (2, s.len() as u32 + 1),
        }
    }

    fn bytes(&self) -> Vec<u8> {
        match self {
            Values::Short(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::Long(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::Double(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::Ascii(s) => s.bytes().chain([0]).collect(),
        }
    }
}

/// One image file directory: its fields, sorted by tag.
struct Ifd(Vec<(u16, Values)>);

impl Ifd {
    /// The directory written at `at`, with its values that do not fit in a field
    /// after it, and `next` as the following directory.
    fn encode(&self, at: u32, next: Option<u32>) -> Vec<u8> {
        let n = self.0.len();
        let fixed = 2 + 12 * n + 4;
        let mut out = Vec::with_capacity(fixed);
        let mut extra: Vec<u8> = Vec::new();
        out.extend_from_slice(&(n as u16).to_le_bytes());
        for (tag, values) in &self.0 {
            let (kind, count) = values.kind_and_count();
            let mut bytes = values.bytes();
            out.extend_from_slice(&tag.to_le_bytes());
            out.extend_from_slice(&kind.to_le_bytes());
            out.extend_from_slice(&count.to_le_bytes());
            if bytes.len() <= 4 {
                bytes.resize(4, 0);
                out.extend_from_slice(&bytes);
            } else {
                let offset = at + fixed as u32 + extra.len() as u32;
                out.extend_from_slice(&offset.to_le_bytes());
                extra.extend_from_slice(&bytes);
                if extra.len() % 2 == 1 {
                    extra.push(0);
                }
            }
        }
        out.extend_from_slice(&next.unwrap_or(0).to_le_bytes());
        out.extend_from_slice(&extra);
        out
    }
}

fn strip_fields(strips: &[(u64, u32)]) -> [(u16, Values); 2] {
    [
        (
            273,
            Values::Long(strips.iter().map(|s| s.0 as u32).collect()),
        ),
        (279, Values::Long(strips.iter().map(|s| s.1).collect())),
    ]
}

/// How a layer's samples are stored: unsigned integers with nodata 0, or IEEE floats
/// with nodata [`RELIEF_NODATA`].
#[derive(Clone, Copy, PartialEq)]
enum Samples {
    Unsigned,
    Float,
}

/// The relief layer's nodata (cells not estimated), metres.
pub const RELIEF_NODATA: f32 = -9999.0;

fn image_ifd(
    level: &LevelPngs,
    w: u32,
    h: u32,
    bits: u16,
    strips: &[(u64, u32)],
    samples: Samples,
) -> Ifd {
    let [offsets, counts] = strip_fields(strips);
    let citation = format!(
        "{}|",
        if level.grid.is_some() {
            GRID_CRS_NAME
        } else {
            CRS_NAME
        }
    );
    // GeoKeyDirectory: version 1.1.0; model user-defined (an engineering CRS), pixels
    // are areas, the citation names it, linear unit metre (EPSG 9001).
    let keys: Vec<u16> = vec![
        1,
        1,
        0,
        4, //
        1024,
        0,
        1,
        32767, //
        1025,
        0,
        1,
        1, //
        1026,
        34737,
        citation.len() as u16,
        0, //
        3076,
        0,
        1,
        9001,
    ];
    // North up: a pixel scale and a tie point; in the grid, rotated: the model
    // transformation's 4 x 4 matrix (GDAL reads either).
    let [a, b, c, d, e, f] = level.geotransform();
    let placement = match level.grid {
        None => vec![
            (
                33550,
                Values::Double(vec![level.resolution_m, level.resolution_m, 0.0]),
            ),
            (
                33922,
                Values::Double(vec![0.0, 0.0, 0.0, level.x_min, level.y_max, 0.0]),
            ),
        ],
        Some(_) => vec![(
            34264,
            Values::Double(vec![
                a, b, 0.0, c, d, e, 0.0, f, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ]),
        )],
    };
    let mut fields = vec![
        (254, Values::Long(vec![0])),
        (256, Values::Long(vec![w])),
        (257, Values::Long(vec![h])),
        (258, Values::Short(vec![bits])),
        (259, Values::Short(vec![8])),
        (262, Values::Short(vec![1])),
        offsets,
        (277, Values::Short(vec![1])),
        (278, Values::Long(vec![ROWS_PER_STRIP])),
        counts,
        (284, Values::Short(vec![1])),
        (
            339,
            Values::Short(vec![if samples == Samples::Float { 3 } else { 1 }]),
        ),
    ];
    fields.extend(placement);
    fields.extend([
        (34735, Values::Short(keys)),
        (34737, Values::Ascii(citation)),
        (
            42113,
            Values::Ascii(match samples {
                Samples::Unsigned => "0".into(),
                Samples::Float => format!("{RELIEF_NODATA}"),
            }),
        ),
    ]);
    Ifd(fields)
}

/// The internal mask GDAL reads: a 1-bit transparency mask of the same size.
fn mask_ifd(w: u32, h: u32, strips: &[(u64, u32)]) -> Ifd {
    let [offsets, counts] = strip_fields(strips);
    Ifd(vec![
        (254, Values::Long(vec![4])),
        (256, Values::Long(vec![w])),
        (257, Values::Long(vec![h])),
        (258, Values::Short(vec![1])),
        (259, Values::Short(vec![8])),
        (262, Values::Short(vec![4])),
        offsets,
        (277, Values::Short(vec![1])),
        (278, Values::Long(vec![ROWS_PER_STRIP])),
        counts,
        (284, Values::Short(vec![1])),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_that_do_not_fit_a_field_follow_the_directory() {
        let ifd = Ifd(vec![
            (256, Values::Long(vec![7])),
            (33550, Values::Double(vec![0.01, 0.01, 0.0])),
        ]);
        let at = 100;
        let bytes = ifd.encode(at, Some(500));
        assert_eq!(u16::from_le_bytes([bytes[0], bytes[1]]), 2);
        // The first field holds its value itself.
        assert_eq!(&bytes[2 + 8..2 + 12], &7u32.to_le_bytes());
        // The second points past the directory (2 + 2*12 + 4 bytes), where its doubles are.
        let offset = u32::from_le_bytes(bytes[2 + 12 + 8..2 + 24].try_into().unwrap());
        assert_eq!(offset, at + 30);
        let first = f64::from_le_bytes(bytes[30..38].try_into().unwrap());
        assert_eq!(first, 0.01);
        assert_eq!(&bytes[26..30], &500u32.to_le_bytes(), "the next directory");
    }
}
