//! Reading frames as grey-level images and writing 8- and 16-bit PNG layers.
//!
//! Frames may be PNG or JPEG, 8- or 16-bit, grey, RGB or RGBA; they are read as grey
//! levels on the 0–255 scale in 8.8 fixed point (16-bit values keep all their bits;
//! colour uses Rec. 601 luma).

use crate::error::{FormatError, Result};
use std::path::Path;

/// A grey-level image on the 0–255 scale in 8.8 fixed point (`data / 256`), row-major:
/// 8-bit sources are exact, 16-bit sources keep all their bits.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
}

impl GrayImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }

    /// From 8-bit grey levels.
    pub fn from_u8(width: u32, height: u32, pixels: &[u8]) -> Self {
        Self {
            width,
            height,
            data: pixels.iter().map(|&v| (v as u16) << 8).collect(),
        }
    }

    /// The grey level at a pixel on the 0–255 scale.
    #[inline]
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[y as usize * self.width as usize + x as usize] as f32 / 256.0
    }

    /// Sets a pixel from a 0–255 grey level (clamped).
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, value: f32) {
        self.data[y as usize * self.width as usize + x as usize] =
            (value * 256.0).round().clamp(0.0, 65535.0) as u16;
    }

    /// Rounds to 8 bits.
    pub fn to_u8(&self) -> Vec<u8> {
        self.data
            .iter()
            .map(|&v| ((v as u32 + 128) >> 8).min(255) as u8)
            .collect()
    }
}

/// Decodes an image file to grey levels. The error says why it could not be read.
pub fn load_gray(path: &Path) -> std::result::Result<GrayImage, String> {
    let bytes =
        std::fs::read(path).map_err(|e| format!("image {} cannot be read: {e}", path.display()))?;
    decode_gray(&bytes, path)
}

/// Decodes an image file's bytes, read from `path`, to grey levels.
pub fn decode_gray(bytes: &[u8], path: &Path) -> std::result::Result<GrayImage, String> {
    if let Some(image) = decode_grey_png(bytes) {
        return Ok(image);
    }
    let img = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("image {} cannot be read: {e}", path.display()))?
        .decode()
        .map_err(|e| format!("image {} cannot be decoded: {e}", path.display()))?;
    Ok(from_dynamic(&img))
}

thread_local! {
    /// The rows a grey PNG decodes into before they are widened (one frame's worth,
    /// kept by each thread from one frame to the next).
    static PNG_ROWS: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A grey 8- or 16-bit PNG decoded straight to grey levels, as [`from_dynamic`] gives
/// them (the frames' common case, without the general decoder's copies); `None` for
/// anything else, or where the file is not sound (the general path says why).
fn decode_grey_png(bytes: &[u8]) -> Option<GrayImage> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
    if !bytes.starts_with(&SIGNATURE) {
        return None;
    }
    // The decoder's own limit on what it allocates stands (64 MiB).
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .ok()?;
    let info = reader.info();
    let (width, height, depth) = (info.width, info.height, info.bit_depth);
    if info.color_type != png::ColorType::Grayscale
        || info.trns.is_some()
        || !matches!(depth, png::BitDepth::Eight | png::BitDepth::Sixteen)
    {
        return None;
    }
    let size = reader.output_buffer_size()?;
    let pixels = width as usize * height as usize;
    let wide = depth == png::BitDepth::Sixteen;
    if size != pixels * if wide { 2 } else { 1 } {
        return None;
    }
    PNG_ROWS.with(|rows| {
        let mut rows = rows.borrow_mut();
        rows.resize(size, 0);
        reader.next_frame(&mut rows).ok()?;
        let data: Vec<u16> = if wide {
            rows.chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect()
        } else {
            rows.iter().map(|&v| (v as u16) << 8).collect()
        };
        // A rare large frame's buffer is not kept.
        if rows.capacity() > 16 << 20 {
            *rows = Vec::new();
        }
        Some(GrayImage {
            width,
            height,
            data,
        })
    })
}

/// Converts any decoded image to grey levels.
pub fn from_dynamic(img: &image::DynamicImage) -> GrayImage {
    use image::DynamicImage as D;
    let (width, height) = (img.width(), img.height());
    let data: Vec<u16> = match img {
        D::ImageLuma8(b) => b.as_raw().iter().map(|&v| (v as u16) << 8).collect(),
        D::ImageLuma16(b) => b.as_raw().clone(),
        D::ImageLumaA16(_) | D::ImageRgb16(_) | D::ImageRgba16(_) => img.to_luma16().into_raw(),
        _ => img
            .to_luma8()
            .as_raw()
            .iter()
            .map(|&v| (v as u16) << 8)
            .collect(),
    };
    GrayImage {
        width,
        height,
        data,
    }
}

/// Writes an 8-bit grey PNG atomically.
pub fn save_png_u8(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<()> {
    encode_png(
        path,
        width,
        height,
        pixels,
        png::BitDepth::Eight,
        png::ColorType::Grayscale,
    )
}

/// Writes an 8-bit RGB PNG atomically.
pub fn save_png_rgb(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<()> {
    encode_png(
        path,
        width,
        height,
        pixels,
        png::BitDepth::Eight,
        png::ColorType::Rgb,
    )
}

/// Writes a 16-bit grey PNG atomically (big-endian samples, as PNG stores them).
pub fn save_png_u16(path: &Path, width: u32, height: u32, pixels: &[u16]) -> Result<()> {
    let bytes = big_endian(pixels);
    encode_png(
        path,
        width,
        height,
        &bytes,
        png::BitDepth::Sixteen,
        png::ColorType::Grayscale,
    )
}

/// 16-bit samples as PNG stores them, big-endian.
pub fn big_endian(pixels: &[u16]) -> Vec<u8> {
    let mut bytes = vec![0u8; 2 * pixels.len()];
    for (out, v) in bytes.chunks_exact_mut(2).zip(pixels) {
        out.copy_from_slice(&v.to_be_bytes());
    }
    bytes
}

fn encode_png(
    path: &Path,
    width: u32,
    height: u32,
    data: &[u8],
    depth: png::BitDepth,
    color: png::ColorType,
) -> Result<()> {
    crate::io::write_atomic_with(path, |file| {
        let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
        encoder.set_depth(depth);
        encoder.set_color(color);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer
            .write_image_data(data)
            .map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })
}

/// Writes an 8-bit grey JPEG atomically.
pub fn save_jpeg_u8(
    path: &Path,
    width: u32,
    height: u32,
    pixels: &[u8],
    quality: u8,
) -> Result<()> {
    crate::io::write_atomic_with(path, |file| {
        let mut w = std::io::BufWriter::new(file);
        let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, quality);
        image::ImageEncoder::write_image(
            encoder,
            pixels,
            width,
            height,
            image::ExtendedColorType::L8,
        )
        .map_err(std::io::Error::other)
    })
}

/// Reads a 16-bit grey PNG (as written by [`save_png_u16`]).
pub fn load_png_u16(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    let img = image::ImageReader::open(path)
        .map_err(|e| FormatError::io(path, e))?
        .decode()
        .map_err(|e| FormatError::invalid(crate::error::Location::file(path), e.to_string()))?;
    let luma = img.to_luma16();
    Ok((luma.width(), luma.height(), luma.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_bytes(width: u32, height: u32, color: png::ColorType, depth: png::BitDepth) -> Vec<u8> {
        let samples = match color {
            png::ColorType::Rgb => 3,
            png::ColorType::GrayscaleAlpha => 2,
            _ => 1,
        } * if depth == png::BitDepth::Sixteen {
            2
        } else {
            1
        };
        let data: Vec<u8> = (0..width as usize * height as usize * samples)
            .map(|i| (i * 37 % 251) as u8)
            .collect();
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(color);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().unwrap();
        writer.write_image_data(&data).unwrap();
        writer.finish().unwrap();
        out
    }

    #[test]
    fn a_grey_png_decodes_to_the_general_decoder_s_grey_levels() {
        let path = Path::new("frame.png");
        for (color, depth) in [
            (png::ColorType::Grayscale, png::BitDepth::Eight),
            (png::ColorType::Grayscale, png::BitDepth::Sixteen),
            (png::ColorType::Rgb, png::BitDepth::Eight),
            (png::ColorType::GrayscaleAlpha, png::BitDepth::Eight),
        ] {
            let bytes = png_bytes(37, 23, color, depth);
            let general = from_dynamic(&image::load_from_memory(&bytes).unwrap());
            let fast = decode_grey_png(&bytes);
            assert_eq!(
                fast.is_some(),
                color == png::ColorType::Grayscale,
                "{color:?} {depth:?}"
            );
            assert_eq!(
                decode_gray(&bytes, path).unwrap(),
                general,
                "{color:?} {depth:?}"
            );
        }
        // Cut short: no image, and the reason names the file.
        let bytes = png_bytes(37, 23, png::ColorType::Grayscale, png::BitDepth::Eight);
        let error = decode_gray(&bytes[..bytes.len() / 2], path).unwrap_err();
        assert!(error.contains("frame.png"), "{error}");
    }
}
