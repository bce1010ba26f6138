//! Per-frame preprocessing (spec §4.1): undistort and project a frame onto the ceiling
//! plane at the mosaic resolution in one inverse-mapping pass ([`warp`]: bilinear;
//! pixels outside the source image are invalid), then patch-normalise it
//! ([`normalise`]: the first paper's Algorithm 1, the box mean over valid pixels only,
//! O(1) per pixel). The vector kernels of both are in [`simd`].

mod normalise;
mod simd;
mod warp;

use crate::grid::PixelRect;
pub use normalise::{NormaliseScratch, patch_normalise, patch_normalise_into};
pub use warp::{
    Back, ProjectionTable, footprint_rect, warp_into, warp_on_back_into, warp_to_mosaic,
};

use crate::geometry::Pose2;
use crate::imageio::GrayImage;

/// The mid-grey of patch normalisation (`2^7 - 1`).
pub const I0: f32 = 127.0;

/// A frame warped onto the mosaic grid: values (0–255 scale in 8.8 fixed point, as in
/// [`GrayImage`]) and validity per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct WarpedPatch {
    pub rect: PixelRect,
    pub value: Vec<u16>,
    pub valid: Vec<u8>,
}

/// The patch-normalised frame on the mosaic grid, ready to add to a mosaic.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedFrame {
    pub rect: PixelRect,
    pub value: Vec<u8>,
    pub valid: Vec<u8>,
}

struct PrepareScratch {
    value: Vec<u16>,
    normalise: NormaliseScratch,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<PrepareScratch> =
        std::cell::RefCell::new(PrepareScratch { value: Vec::new(), normalise: NormaliseScratch::default() });
}

/// Both steps: a frame ready for the mosaic. `reuse` may hand in the buffers of a
/// frame already added, to save allocating them again.
pub fn prepare_frame(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    l_patch: u32,
    gamma: f64,
    reuse: Option<PreparedFrame>,
) -> PreparedFrame {
    prepare_frame_within(
        image,
        table,
        world_from_camera,
        resolution_m,
        l_patch,
        gamma,
        None,
        reuse,
    )
}

/// [`prepare_frame`] over the part of the footprint inside `within` (all of it where
/// `None`): the pixels near its edges are normalised over the part of their patch
/// inside it.
#[allow(clippy::too_many_arguments)]
pub fn prepare_frame_within(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    l_patch: u32,
    gamma: f64,
    within: Option<PixelRect>,
    reuse: Option<PreparedFrame>,
) -> PreparedFrame {
    prepare_frame_on_back(
        image,
        table,
        world_from_camera,
        resolution_m,
        l_patch,
        gamma,
        within,
        None,
        reuse,
    )
}

/// [`prepare_frame_within`] onto the back where its relief is known
/// ([`warp_on_back_into`]; `None`: the nominal plane).
#[allow(clippy::too_many_arguments)]
pub fn prepare_frame_on_back(
    image: &GrayImage,
    table: &ProjectionTable,
    world_from_camera: &Pose2,
    resolution_m: f64,
    l_patch: u32,
    gamma: f64,
    within: Option<PixelRect>,
    back: Option<Back<'_>>,
    reuse: Option<PreparedFrame>,
) -> PreparedFrame {
    let (mut out, mut valid) = match reuse {
        Some(f) => (f.value, f.valid),
        None => (Vec::new(), Vec::new()),
    };
    let rect = SCRATCH.with(|cell| {
        let mut guard = cell.borrow_mut();
        let scratch = &mut *guard;
        let rect = warp_on_back_into(
            image,
            table,
            world_from_camera,
            resolution_m,
            within,
            back,
            &mut scratch.value,
            &mut valid,
        );
        let (w, h) = (rect.width as usize, rect.height as usize);
        patch_normalise_into(
            &scratch.value,
            &valid,
            w,
            h,
            l_patch as usize,
            gamma as f32,
            &mut scratch.normalise,
            &mut out,
        );
        rect
    });
    PreparedFrame {
        rect,
        value: out,
        valid,
    }
}

#[cfg(test)]
mod tests {
    use super::normalise::{output_row, prefix_row};
    use super::*;
    use crate::camera::{Camera, Intrinsics, Lens};
    use crate::geometry::Pose2;
    use crate::grid::pixel_centre_in_world;
    use crate::imageio::GrayImage;

    /// Reference box mean over valid pixels, by brute force.
    fn brute(value: &[f32], valid: &[u8], w: usize, h: usize, l: usize, gamma: f32) -> Vec<u8> {
        let r = l as i64 / 2;
        let mut out = vec![0u8; w * h];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let i = (y as usize) * w + x as usize;
                if valid[i] == 0 {
                    continue;
                }
                let (mut s, mut c) = (0.0f64, 0.0f64);
                for yy in (y - r).max(0)..=(y + r).min(h as i64 - 1) {
                    for xx in (x - r).max(0)..=(x + r).min(w as i64 - 1) {
                        let j = yy as usize * w + xx as usize;
                        if valid[j] != 0 {
                            s += value[j] as f64;
                            c += 1.0;
                        }
                    }
                }
                out[i] = (127.0 + gamma as f64 * (value[i] as f64 - s / c))
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    #[test]
    fn an_image_without_a_two_by_two_neighbourhood_samples_nothing() {
        // One pixel wide (the survey refuses such cameras; the warp must not underflow).
        for (iw, ih) in [(1usize, 5usize), (5, 1), (1, 1), (0, 0)] {
            let src = vec![1000u16; iw * ih];
            let (us, vs) = (vec![0.0f32; 9], vec![0.0f32; 9]);
            let (mut out, mut ok) = (vec![7u16; 9], vec![0u8; 9]);
            warp::gather_row(&src, iw, ih, &us, &vs, &mut out, &mut ok);
            assert!(out.iter().all(|&v| v == 7) && ok.iter().all(|&v| v == 0));
        }
    }

    #[test]
    fn constant_image_normalises_to_mid_grey() {
        let (w, h) = (9, 7);
        let out = patch_normalise(&vec![42.0; w * h], &vec![1; w * h], w, h, 3, 2.0);
        assert!(out.iter().all(|&v| v == 127));
    }

    #[test]
    fn step_edge_hand_computed() {
        // One row: 10 10 10 40 40 40, window 3, gamma 2.
        let value = [10.0, 10.0, 10.0, 40.0, 40.0, 40.0];
        let out = patch_normalise(&value, &[1; 6], 6, 1, 3, 2.0);
        // Means: 10, 10, 20, 30, 40, 40 (the border windows are clipped).
        assert_eq!(out, vec![127, 127, 107, 147, 127, 127]);
    }

    #[test]
    fn invalid_pixels_do_not_enter_the_mean() {
        // The middle pixel is invalid and holds a huge value that must be ignored.
        let value = [100.0, 100.0, 9999.0, 100.0, 100.0];
        let valid = [1, 1, 0, 1, 1];
        let out = patch_normalise(&value, &valid, 5, 1, 3, 3.0);
        assert_eq!(out, vec![127, 127, 0, 127, 127]);
    }

    #[test]
    fn clamps_to_the_8_bit_range() {
        let value = [0.0, 0.0, 255.0, 0.0, 0.0];
        let out = patch_normalise(&value, &[1; 5], 5, 1, 5, 4.0);
        assert_eq!(out[2], 255);
        assert_eq!(out[1], 0);
    }

    /// A row of normalisation inputs: values, validity, window sums and counts.
    pub(super) type OutputRowCase = (Vec<u16>, Vec<u8>, Vec<u32>, Vec<u32>);

    /// Random window sums of a row of 203 pixels (an odd length, so every kernel has a
    /// tail), some pixels invalid.
    pub(super) fn output_row_case() -> OutputRowCase {
        let mut rng = crate::rng::Rng::new(5);
        let n = 203;
        let vals: Vec<u16> = (0..n).map(|_| (rng.next_u64() % 65_536) as u16).collect();
        let oks: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.3) as u8).collect();
        let vc: Vec<u32> = (0..n).map(|_| (rng.next_u64() % 442) as u32).collect();
        let vs: Vec<u32> = vc
            .iter()
            .map(|&c| (rng.next_u64() % (c as u64 * 65_535 + 1)) as u32)
            .collect();
        (vals, oks, vs, vc)
    }

    /// Algorithm 1's output row, one pixel at a time.
    pub(super) fn reference_output_row(case: &OutputRowCase, gamma: f32) -> Vec<u8> {
        let (vals, oks, vs, vc) = case;
        (0..vals.len())
            .map(|i| {
                let mean = vs[i] as f32 / (vc[i].max(1) as f32);
                let y = ((I0 + gamma * (vals[i] as f32 - mean) * (1.0 / 256.0)).clamp(0.0, 255.0)
                    + 0.5) as u8;
                if oks[i] != 0 { y } else { 0 }
            })
            .collect()
    }

    /// Rows of `n` values (every fifth saturated) and validity flags, for prefix sums.
    pub(super) fn prefix_case(rng: &mut crate::rng::Rng, n: usize) -> (Vec<u16>, Vec<u8>) {
        let vals: Vec<u16> = (0..n)
            .map(|i| {
                if i % 5 == 0 {
                    u16::MAX
                } else {
                    (rng.uniform() * 65535.0) as u16
                }
            })
            .collect();
        let oks: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.3) as u8).collect();
        (vals, oks)
    }

    #[test]
    fn the_output_row_gives_algorithm_1_s_bytes() {
        let case = output_row_case();
        let (vals, oks, vs, vc) = &case;
        for gamma in [0.5f32, 2.0, 7.3] {
            let mut fast = vec![9u8; vals.len()];
            output_row(vals, oks, vs, vc, gamma, &mut fast);
            assert_eq!(fast, reference_output_row(&case, gamma), "gamma {gamma}");
        }
    }

    #[test]
    fn running_sums_match_brute_force() {
        let (w, h) = (37, 23);
        let mut rng = crate::rng::Rng::new(9);
        let value: Vec<f32> = (0..w * h).map(|_| rng.range(0.0, 255.0) as f32).collect();
        let valid: Vec<u8> = (0..w * h).map(|_| (rng.uniform() > 0.2) as u8).collect();
        for l in [3, 7, 15] {
            let fast = patch_normalise(&value, &valid, w, h, l, 2.0);
            let slow = brute(&value, &valid, w, h, l, 2.0);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (*a as i32 - *b as i32).abs())
                .max()
                .unwrap();
            assert!(worst <= 1, "l={l}: worst difference {worst}");
        }
    }

    #[test]
    fn row_prefix_sums_are_exact() {
        let mut rng = crate::rng::Rng::new(4);
        for n in [0, 1, 15, 16, 17, 47, 48, 700] {
            let (vals, oks) = prefix_case(&mut rng, n);
            let (mut ps, mut pc) = (vec![0u32; n], vec![0u32; n]);
            prefix_row(&vals, &oks, &mut ps, &mut pc);
            let (mut s, mut c) = (0u32, 0u32);
            for i in 0..n {
                s += if oks[i] != 0 { vals[i] as u32 } else { 0 };
                c += oks[i] as u32;
                assert_eq!((ps[i], pc[i]), (s, c), "n={n}, i={i}");
            }
        }
    }

    /// A 64×48 pinhole camera with some distortion, 2 m below the ceiling.
    fn small_camera(vehicle_from_camera: Pose2) -> Camera {
        Camera {
            id: "c".into(),
            intrinsics: Intrinsics::new(
                64,
                48,
                40.0,
                40.0,
                31.5,
                23.5,
                Lens::Pinhole([-0.1, 0.01, 0.0, 0.0, 0.0]),
            ),
            vehicle_from_camera,
            ceiling_distance_m: 2.0,
        }
    }

    #[test]
    fn a_cropped_table_knows_the_image_rows_it_reads() {
        let camera = small_camera(Pose2::new(0.0, 0.0, 0.0));
        // Values encode the image row, so a warped pixel tells which rows it read.
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, v as f32 * 4.0);
            }
        }
        let res = 0.02;
        let full = ProjectionTable::new(&camera, res * 4.0);
        assert_eq!(full.source_rows, [0, 48]);
        let table = full.cropped(1.2, 0.8);
        let [first, end] = table.source_rows;
        assert!(first > 0 && end < 48, "{first}..{end}");
        for heading in [0.0, 0.4, 1.3] {
            let patch = warp_to_mosaic(&image, &table, &Pose2::new(1.0, 2.0, heading), res);
            let mut checked = 0;
            for (&x, &ok) in patch.value.iter().zip(&patch.valid) {
                if ok == 1 {
                    let v = x as f32 / 256.0 / 4.0;
                    assert!(
                        v >= first as f32 && v <= (end - 1) as f32,
                        "{v}: {first}..{end}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 500, "{checked}");
        }
    }

    #[test]
    fn a_back_raised_everywhere_is_seen_as_a_camera_that_far_from_its_plane() {
        let near = small_camera(Pose2::new(0.3, 0.1, 0.2));
        let far = Camera {
            ceiling_distance_m: 2.1,
            ..near.clone()
        };
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, (u as f32 * 3.0 + v as f32 * 1.7) % 250.0);
            }
        }
        let res = 0.02;
        let world_from_camera = Pose2::new(3.0, -1.0, 0.7) * near.vehicle_from_camera;
        let warp = |camera: &Camera, back: Option<Back<'_>>| {
            let (mut value, mut valid) = (Vec::new(), Vec::new());
            let table = ProjectionTable::new(camera, res * 4.0);
            let within = footprint_rect(
                &ProjectionTable::new(&near, res * 4.0),
                &world_from_camera,
                res,
            );
            warp_on_back_into(
                &image,
                &table,
                &world_from_camera,
                res,
                Some(within),
                back,
                &mut value,
                &mut valid,
            );
            (value, valid)
        };
        let mut relief =
            crate::relief::Relief::covering(0.1, [-5.0, -5.0, 10.0, 5.0], 1 << 20).unwrap();
        relief.heights_m.fill(0.0);
        fn back(relief: &crate::relief::Relief) -> Option<Back<'_>> {
            Some(Back {
                relief,
                ceiling_distance_m: 2.0,
            })
        }
        // A back on the plane is the plane's warp (to the rounding of its arithmetic).
        let close = |a: &(Vec<u16>, Vec<u8>), b: &(Vec<u16>, Vec<u8>)| {
            let mut compared = 0;
            for i in 0..a.0.len() {
                if a.1[i] == 1 && b.1[i] == 1 {
                    assert!((a.0[i] as i32 - b.0[i] as i32).abs() <= 256, "{i}");
                    compared += 1;
                }
            }
            let valid = |v: &[u8]| v.iter().filter(|&&x| x == 1).count();
            let (na, nb) = (valid(&a.1), valid(&b.1));
            assert!(
                compared * 100 >= na.max(nb) * 98,
                "{compared} of {na}, {nb}"
            );
            assert!(compared > 1000, "{compared}");
        };
        close(&warp(&near, back(&relief)), &warp(&near, None));
        // 10 cm above it everywhere: what the plane's warp of a camera 2.1 m below sees.
        relief.heights_m.fill(0.1);
        close(&warp(&near, back(&relief)), &warp(&far, None));
    }

    #[test]
    fn warp_places_pixels_where_the_camera_model_says() {
        let camera = small_camera(Pose2::new(0.3, 0.1, 0.2));
        // An image whose value encodes its column: the warped value must match the
        // column the lens model gives for each mosaic pixel.
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, u as f32 * 2.0);
            }
        }
        let res = 0.02;
        let table = ProjectionTable::new(&camera, res * 4.0);
        let world_from_vehicle = Pose2::new(3.0, -1.0, 0.7);
        let world_from_camera = world_from_vehicle * camera.vehicle_from_camera;
        let patch = warp_to_mosaic(&image, &table, &world_from_camera, res);
        let mut checked = 0;
        for row in 0..patch.rect.height as i64 {
            for col in 0..patch.rect.width as i64 {
                let i = (row * patch.rect.width as i64 + col) as usize;
                let world = pixel_centre_in_world(patch.rect.c0 + col, patch.rect.q0 + row, res);
                let pixel = camera.world_to_pixel(&world_from_vehicle, world);
                let inside = pixel
                    .is_some_and(|p| p[0] >= 0.5 && p[1] >= 0.5 && p[0] <= 62.5 && p[1] <= 46.5);
                if patch.valid[i] == 1 {
                    let p = pixel.expect("valid pixels are imaged");
                    // 8.8 fixed point: one step is 1/256 of a grey level.
                    let got = patch.value[i] as f32 / 256.0;
                    assert!(
                        (got - 2.0 * p[0] as f32).abs() < 0.02,
                        "{got} vs {}",
                        2.0 * p[0]
                    );
                    checked += 1;
                } else {
                    assert!(
                        !inside,
                        "pixel {pixel:?} inside the image but marked invalid"
                    );
                }
            }
        }
        assert!(checked > 500, "{checked}");
    }

    #[test]
    fn a_fisheye_frame_is_mosaicked_within_its_stretch_and_a_pinhole_frame_whole() {
        let mut image = GrayImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                image.set(u, v, (u + v) as f32);
            }
        }
        let res = 0.05;
        let world_from_camera = Pose2::new(1.0, 2.0, 0.3);
        let fisheye = Camera {
            intrinsics: Intrinsics::new(
                64,
                48,
                27.0,
                27.0,
                31.5,
                23.5,
                Lens::Fisheye([0.04, -0.012, 0.003, -0.0008]),
            ),
            ..small_camera(Pose2::new(0.0, 0.0, 0.0))
        };
        let full = ProjectionTable::new(&fisheye, res * 4.0);
        let kept = full.within_stretch(&fisheye, 3.0);
        let radius_m = fisheye.ceiling_distance_m * fisheye.intrinsics.radius_within_stretch(3.0);
        let [x0, y0, x1, y1] = kept.footprint_in_camera;
        assert!(x0 >= -radius_m && y0 >= -radius_m && x1 <= radius_m && y1 <= radius_m);
        assert!(full.footprint_in_camera[2] > 2.0 * radius_m);
        let a = warp_to_mosaic(&image, &full, &world_from_camera, res);
        let b = warp_to_mosaic(&image, &kept, &world_from_camera, res);
        let (mut inside, mut outside) = (0, 0);
        for row in 0..a.rect.height as i64 {
            for col in 0..a.rect.width as i64 {
                let (c, q) = (a.rect.c0 + col, a.rect.q0 + row);
                let i = (row * a.rect.width as i64 + col) as usize;
                let world = pixel_centre_in_world(c, q, res);
                let from_camera = world_from_camera.distance(&Pose2::new(world[0], world[1], 0.0));
                let in_rect = c >= b.rect.c0
                    && q >= b.rect.q0
                    && c < b.rect.c0 + b.rect.width as i64
                    && q < b.rect.q0 + b.rect.height as i64;
                let in_b = in_rect.then(|| {
                    let j = ((q - b.rect.q0) * b.rect.width as i64 + (c - b.rect.c0)) as usize;
                    (b.valid[j], b.value[j])
                });
                if a.valid[i] == 0 {
                    continue;
                }
                if from_camera < radius_m - 2.0 * res * 4.0 {
                    // Well inside: the same sample, to the rounding of the table's
                    // coordinates (in `f32` from each warp's own corner: a 256th of a
                    // grey level).
                    let Some((1, value)) = in_b else {
                        panic!("{from_camera}: {in_b:?}");
                    };
                    assert!(value.abs_diff(a.value[i]) <= 2, "{from_camera}: {value}");
                    inside += 1;
                } else if from_camera > radius_m + 1e-9 {
                    assert!(in_b.is_none_or(|(ok, _)| ok == 0), "{from_camera}");
                    outside += 1;
                }
            }
        }
        assert!(inside > 1000 && outside > inside, "{inside} {outside}");

        let pinhole = small_camera(Pose2::new(0.0, 0.0, 0.0));
        let full = ProjectionTable::new(&pinhole, res * 4.0);
        let kept = full.within_stretch(&pinhole, 3.0);
        assert_eq!(kept.footprint_in_camera, full.footprint_in_camera);
        let a = warp_to_mosaic(&image, &full, &world_from_camera, res);
        let b = warp_to_mosaic(&image, &kept, &world_from_camera, res);
        assert_eq!((a.rect, a.value, a.valid), (b.rect, b.value, b.valid));
    }
}
