//! Writing an image message as a survey frame's file: compressed bytes kept as they
//! are (checked by signature and size), raw pixels as a PNG (grey 8 or 16 bit, or RGB).
//! `Ok(Err(why))` is an image left out, `Err` a failed write.

use super::BagError;
use super::cdr;
use std::path::Path;

fn size_mismatch((w, h): (u32, u32), (width, height): (u32, u32)) -> String {
    format!("the image is {w}x{h}, the camera's calibration is for {width}x{height}")
}

/// The file a compressed image is kept in, its bytes as they are; `Ok(Err)` for an
/// image left out, `Err` for a failed write.
pub(super) fn write_compressed(
    data: &[u8],
    images: &Path,
    frame_id: &str,
    width: u32,
    height: u32,
) -> Result<Result<String, String>, BagError> {
    let msg = match cdr::compressed_image(data) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("undecodable: {e}"))),
    };
    let format = msg.format.to_ascii_lowercase();
    let (ext, magic_ok) = if format.contains("png") {
        ("png", msg.data.starts_with(&[0x89, b'P', b'N', b'G']))
    } else if format.contains("jpeg") || format.contains("jpg") {
        ("jpg", msg.data.starts_with(&[0xFF, 0xD8]))
    } else {
        return Ok(Err(format!(
            "compressed format `{}` is not supported (jpeg or png)",
            msg.format
        )));
    };
    if !magic_ok {
        return Ok(Err(format!(
            "the data is not a {ext} file although the format says `{}`",
            msg.format
        )));
    }
    let size = image::ImageReader::new(std::io::Cursor::new(msg.data))
        .with_guessed_format()
        .map_err(|e| e.to_string())
        .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()));
    match size {
        Ok((w, h)) if (w, h) == (width, height) => {}
        Ok((w, h)) => return Ok(Err(size_mismatch((w, h), (width, height)))),
        Err(e) => return Ok(Err(format!("the {ext} cannot be read: {e}"))),
    }
    let name = format!("images/{frame_id}.{ext}");
    crate::io::write_atomic(&images.join(format!("{frame_id}.{ext}")), msg.data)?;
    Ok(Ok(name))
}

/// A raw image written as a PNG (grey 8 or 16 bit, or RGB), rows packed.
pub(super) fn write_raw(
    data: &[u8],
    images: &Path,
    frame_id: &str,
    width: u32,
    height: u32,
) -> Result<Result<String, String>, BagError> {
    let msg = match cdr::image(data) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("undecodable: {e}"))),
    };
    if (msg.width, msg.height) != (width, height) {
        return Ok(Err(size_mismatch((msg.width, msg.height), (width, height))));
    }
    let (channels, bytes_per_sample) = match msg.encoding.as_str() {
        "mono8" | "8UC1" => (1, 1),
        "mono16" | "16UC1" => (1, 2),
        "rgb8" | "bgr8" => (3, 1),
        "rgba8" | "bgra8" => (4, 1),
        other => {
            return Ok(Err(format!(
                "encoding `{other}` is not supported (mono8, mono16, rgb8, bgr8, rgba8, bgra8)"
            )));
        }
    };
    let (w, h) = (width as usize, height as usize);
    let row = w * channels * bytes_per_sample;
    let step = msg.step as usize;
    if step < row || msg.data.len() < step.saturating_mul(h - 1) + row {
        return Ok(Err(format!(
            "{} bytes with step {step} cannot hold {w}x{h} {}",
            msg.data.len(),
            msg.encoding
        )));
    }
    let rows = (0..h).map(|y| &msg.data[y * step..y * step + row]);
    let path = images.join(format!("{frame_id}.png"));
    match (channels, bytes_per_sample) {
        (1, 1) => {
            let pixels: Vec<u8> = rows.flatten().copied().collect();
            crate::imageio::save_png_u8(&path, width, height, &pixels)?;
        }
        (1, _) => {
            let pixels: Vec<u16> = rows
                .flat_map(|r| r.chunks_exact(2))
                .map(|b| match msg.is_bigendian {
                    true => u16::from_be_bytes([b[0], b[1]]),
                    false => u16::from_le_bytes([b[0], b[1]]),
                })
                .collect();
            crate::imageio::save_png_u16(&path, width, height, &pixels)?;
        }
        (n, _) => {
            let bgr = msg.encoding.starts_with("bgr");
            let mut pixels = Vec::with_capacity(w * h * 3);
            for px in rows.flat_map(|r| r.chunks_exact(n)) {
                if bgr {
                    pixels.extend_from_slice(&[px[2], px[1], px[0]]);
                } else {
                    pixels.extend_from_slice(&px[..3]);
                }
            }
            crate::imageio::save_png_rgb(&path, width, height, &pixels)?;
        }
    }
    Ok(Ok(format!("images/{frame_id}.png")))
}
