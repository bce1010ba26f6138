//! The flat field of a camera: what its lamp, vignetting and sensor put in every frame
//! alike, as the mean of the camera's reference frames, blurred. Registration divides it out
//! first. A pattern fixed to the camera moves with it, so it pulls a fit towards no
//! motion at all; in the simulator's frames it biased the affine misfit's rotation by
//! 0.4 mrad a pair, and divided out the bias is gone.

use crate::imageio::GrayImage;
use crate::survey::Survey;
use rayon::prelude::*;

/// Frames averaged per camera, at most.
const FRAMES: usize = 64;
/// Half-width of the box blur (applied twice), pixels: wider than the ceiling's texture,
/// narrower than the lamp's falloff.
const BLUR_HALF_PX: usize = 15;

/// A camera's gain per pixel: the mean image's mean over the mean image.
pub struct FlatField {
    width: u32,
    height: u32,
    gain: Vec<f32>,
}

/// The frames the flat field of `camera` is the mean of: up to [`FRAMES`] of its
/// reference frames, evenly through the survey; none with fewer than 8 (too few to
/// average the ceiling away). All of the camera's reference frames, not only those a
/// build registers, and those a curator excluded too (the lamp lit them alike), so
/// that no anchor, exclusion or review changes the flat field, and with it every
/// registration's inputs.
pub fn frames_of_camera(survey: &Survey, camera: usize) -> Vec<usize> {
    let frames: Vec<usize> = (0..survey.frames.len())
        .filter(|&i| {
            let f = &survey.frames[i];
            f.camera == camera
                && f.role == crate::survey::Role::Reference
                && (!survey.is_skipped(&f.frame_id) || survey.is_excluded(&f.frame_id))
        })
        .collect();
    if frames.len() < 8 {
        return Vec::new();
    }
    let step = frames.len().div_ceil(FRAMES);
    frames.iter().step_by(step).copied().collect()
}

/// The flat field of the frames `picked` ([`frames_of_camera`]); `None` without a
/// readable image.
pub fn of_frames(survey: &Survey, picked: &[usize]) -> Option<FlatField> {
    if picked.is_empty() {
        return None;
    }
    let images: Vec<std::sync::Arc<GrayImage>> = picked
        .par_iter()
        .filter_map(|&i| {
            let frame = survey.frames.get(i)?;
            survey.frame_image(frame).ok()
        })
        .collect();
    mean_of(&images)
}

/// The flat field of these images (of one size; others are left out).
pub fn mean_of<I: std::borrow::Borrow<GrayImage> + Sync>(images: &[I]) -> Option<FlatField> {
    let first = images.first()?.borrow();
    let (width, height) = (first.width, first.height);
    let (w, h) = (width as usize, height as usize);
    let used: Vec<&GrayImage> = images
        .par_iter()
        .map(|im| im.borrow())
        .filter(|im| im.width == width && im.height == height && has_texture(im))
        .collect();
    let n = used.len() as f64;
    if w == 0 || h == 0 || used.is_empty() {
        return None;
    }
    // Whole numbers, summed exactly (as the `f64` sum they replace was), a band of rows
    // at a time in parallel.
    let mut sum = vec![0u64; w * h];
    sum.par_chunks_mut(w * 16)
        .enumerate()
        .for_each(|(k, band)| {
            let from = k * w * 16;
            for image in &used {
                if let Some(data) = image.data.get(from..from + band.len()) {
                    for (s, &v) in band.iter_mut().zip(data) {
                        *s += v as u64;
                    }
                }
            }
        });
    let mean: Vec<f64> = sum.iter().map(|&s| s as f64 / n).collect();
    let field = blur(&blur(&mean, w, h), w, h);
    let overall = field.iter().sum::<f64>() / field.len() as f64;
    Some(FlatField {
        width,
        height,
        gain: field
            .iter()
            .map(|&f| (overall / f.max(1.0)) as f32)
            .collect(),
    })
}

/// Whether `image` has texture of its own: at least [`MIN_TEXTURED_FRACTION`] of its
/// horizontally neighbouring pixels differ. A frame without (plain grey, a frame blown
/// out white) is neither averaged into the field nor flattened: multiplied by the
/// field's smooth gain and rounded to whole grey levels, it would show the gain's
/// contours, a pattern fixed to the camera that registers two such frames to each other
/// as if they had not moved.
pub fn has_texture(image: &GrayImage) -> bool {
    let w = image.width as usize;
    if w < 2 {
        return false;
    }
    let rows = image.data.chunks_exact(w);
    let pairs = rows.len() * (w - 1);
    // Counted row by row until there are enough: a frame with texture has them in its
    // first rows.
    let needed = MIN_TEXTURED_FRACTION * pairs as f64;
    let mut differ = 0usize;
    for row in rows {
        differ += row.windows(2).filter(|step| step[0] != step[1]).count();
        if differ as f64 >= needed {
            return true;
        }
    }
    false
}

/// The fraction of neighbouring pixels that differ in a frame with texture: sensor
/// noise alone makes most of them differ.
const MIN_TEXTURED_FRACTION: f64 = 0.01;

/// A box blur of `BLUR_HALF_PX` each side, separable, by running sums (the box shrinks
/// at the borders).
fn blur(src: &[f64], w: usize, h: usize) -> Vec<f64> {
    let k = BLUR_HALF_PX;
    let mut rows = vec![0f64; w * h];
    for y in 0..h {
        let line = &src[y * w..(y + 1) * w];
        let mut prefix = vec![0f64; w + 1];
        for x in 0..w {
            prefix[x + 1] = prefix[x] + line[x];
        }
        for x in 0..w {
            let (a, b) = (x.saturating_sub(k), (x + k).min(w - 1));
            rows[y * w + x] = (prefix[b + 1] - prefix[a]) / (b - a + 1) as f64;
        }
    }
    let mut out = vec![0f64; w * h];
    let mut prefix = vec![0f64; h + 1];
    for x in 0..w {
        for y in 0..h {
            prefix[y + 1] = prefix[y] + rows[y * w + x];
        }
        for y in 0..h {
            let (a, b) = (y.saturating_sub(k), (y + k).min(h - 1));
            out[y * w + x] = (prefix[b + 1] - prefix[a]) / (b - a + 1) as f64;
        }
    }
    out
}

impl FlatField {
    /// `image` with the field divided out; an image of another size, or one without
    /// texture of its own ([`has_texture`]), as it is.
    pub fn flattened(&self, image: &GrayImage) -> GrayImage {
        if image.width != self.width || image.height != self.height || !has_texture(image) {
            return image.clone();
        }
        let data = crate::cpu::compiled_for_vectors(
            #[inline(always)]
            || {
                image
                    .data
                    .iter()
                    .zip(&self.gain)
                    // Rounded half up (the values are not negative): a form the compiler
                    // turns into vector instructions, where `round` is a call a pixel.
                    .map(|(&v, &g)| (v as f32 * g + 0.5).min(u16::MAX as f32) as u16)
                    .collect()
            },
        );
        GrayImage {
            width: image.width,
            height: image.height,
            data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pattern_every_frame_shares_is_divided_out() {
        // A lamp's falloff fixed to the camera over a texture that moves frame to frame.
        let (w, h) = (320u32, 240u32);
        let lamp = |x: u32, y: u32| {
            let (dx, dy) = (x as f64 - 110.0, y as f64 - 90.0);
            0.35 + 0.65 * (-(dx * dx + dy * dy) / 30_000.0).exp()
        };
        let texture = |x: u32, y: u32, k: u32| {
            let v = ((x + 7 * k).wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503)) % 97;
            100.0 + v as f64
        };
        let images: Vec<GrayImage> = (0..40)
            .map(|k| GrayImage {
                width: w,
                height: h,
                data: (0..h)
                    .flat_map(|y| {
                        (0..w).map(move |x| (lamp(x, y) * texture(x, y, k)).round() as u16)
                    })
                    .collect(),
            })
            .collect();
        let field = mean_of(&images).unwrap();
        let flat = field.flattened(&images[3]);
        // Away from the borders the lamp's falloff (2.2 : 1 between these blocks) is
        // gone to a few percent: compare the mean of a bright and a dark block.
        let block = |im: &GrayImage, x0: u32, y0: u32| {
            let mut s = 0.0;
            for y in y0..y0 + 20 {
                for x in x0..x0 + 20 {
                    s += im.data[(y * w + x) as usize] as f64;
                }
            }
            s / 400.0
        };
        let before = block(&images[3], 100, 80) / block(&images[3], 260, 190);
        let after = block(&flat, 100, 80) / block(&flat, 260, 190);
        assert!(before > 1.8, "{before}");
        assert!((after - 1.0).abs() < 0.04, "{after}");
        // An image of another size passes unchanged.
        let other = GrayImage {
            width: 3,
            height: 1,
            data: vec![1, 2, 3],
        };
        assert_eq!(field.flattened(&other).data, vec![1, 2, 3]);
        // A frame of plain grey stays plain grey (the field's rounded gain would draw
        // its contours into it), and frames like it do not count in the field.
        let grey = GrayImage {
            width: w,
            height: h,
            data: vec![120; (w * h) as usize],
        };
        assert!(!has_texture(&grey) && has_texture(&images[3]));
        assert_eq!(field.flattened(&grey).data, grey.data);
        let mut with_grey = images.clone();
        with_grey.extend(std::iter::repeat_n(grey, 10));
        assert_eq!(mean_of(&with_grey).unwrap().gain, field.gain);
    }
}
