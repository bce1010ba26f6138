//! A query's patches on the mosaic grid at each candidate heading and pyramid factor,
//! made on first use. At full resolution a patch is warped from the raw frame at its
//! heading and patch-normalised (exact, as spec §4.1 says). The coarser factors only
//! steer the search: there the exact patch at the coarse heading is downsampled and
//! rotated to each heading, which costs a small fraction of a warp per heading.

use std::collections::HashMap;
use std::rc::Rc;

use super::score::Patch;
use crate::camera::Camera;
use crate::geometry::{Pose2, wrap_angle};
use crate::grid::box_rect;
use crate::imageio::GrayImage;
use crate::preprocess::{Back, PreparedFrame, ProjectionTable, prepare_frame_on_back};

/// The patches of one query, by heading index and pyramid factor.
pub(super) struct QueryPatches<'a> {
    image: &'a GrayImage,
    camera: &'a Camera,
    coarse: Pose2,
    offsets: &'a [f64],
    resolution_m: f64,
    l_patch: u32,
    gamma: f64,
    /// The ceiling-to-pixel table cropped to the matching window.
    exact: Rc<ProjectionTable>,
    /// The matching window in camera axes.
    crop: [f64; 4],
    /// The exact patch at the coarse heading, downsampled per factor.
    base: Option<Vec<(usize, Sampler)>>,
    made: HashMap<(usize, usize), Rc<Patch>>,
    /// The back the exact patches are projected onto (heights over the nominal plane,
    /// the camera's distance to it), where the search looks again on the back.
    back: Option<(crate::relief::Relief, f64)>,
}

impl<'a> QueryPatches<'a> {
    #[allow(clippy::too_many_arguments)] // the frame, its camera and pose, and the settings
    pub fn new(
        image: &'a GrayImage,
        camera: &'a Camera,
        coarse: Pose2,
        offsets: &'a [f64],
        resolution_m: f64,
        l_patch: u32,
        gamma: f64,
        window_m: [f64; 2],
    ) -> Self {
        let exact = cached_table(camera, resolution_m * 4.0, window_m);
        let crop = exact.footprint_in_camera;
        Self {
            image,
            camera,
            coarse,
            offsets,
            resolution_m,
            l_patch,
            gamma,
            exact,
            crop,
            base: None,
            made: HashMap::new(),
            back: None,
        }
    }

    /// These patches projected onto `relief` (placed where the patches are, in world
    /// coordinates at the coarse pose) `ceiling_distance_m` above the camera.
    pub fn on_back(mut self, relief: crate::relief::Relief, ceiling_distance_m: f64) -> Self {
        self.back = Some((relief, ceiling_distance_m));
        self
    }

    /// `world_from_camera` at heading index `k`.
    fn world_from_camera(&self, k: usize) -> Pose2 {
        let off = self.offsets.get(k).copied().unwrap_or(0.0);
        let c = self.coarse;
        Pose2::new(c.x, c.y, wrap_angle(c.theta + off)) * self.camera.vehicle_from_camera
    }

    /// The patch at heading `k` and factor `f` (1, 2, 4 or 8).
    pub fn get(&mut self, k: usize, f: usize) -> Rc<Patch> {
        if let Some(p) = self.made.get(&(k, f)) {
            return p.clone();
        }
        let frame = if f <= 1 {
            // On the nominal plane where the patches have no back.
            let back = self.back.as_ref().map(|(relief, h)| Back {
                relief,
                ceiling_distance_m: *h,
            });
            prepare_frame_on_back(
                self.image,
                &self.exact,
                &self.world_from_camera(k),
                self.resolution_m,
                self.l_patch,
                self.gamma,
                None,
                back,
                None,
            )
        } else {
            self.rotated(k, f)
        };
        let patch = Rc::new(Patch::new(frame));
        self.made.insert((k, f), patch.clone());
        patch
    }

    /// The heading-`k` patch at factor `f`, resampled from the downsampled base patch.
    fn rotated(&mut self, k: usize, f: usize) -> PreparedFrame {
        let centre = self.offsets.len() / 2;
        let world_from_base = self.world_from_camera(centre);
        let world_from_k = self.world_from_camera(k);
        let rf = self.resolution_m * f as f64;
        let crop = self.crop;
        let rect = box_rect(crop, &world_from_k, rf);
        let base = self.base_at(f);
        let (w, h) = (rect.width as usize, rect.height as usize);
        let mut value = vec![0u8; w * h];
        let mut valid = vec![0u8; w * h];
        let Some(base) = base else {
            return PreparedFrame { rect, value, valid };
        };
        let k_from_world = world_from_k.inverse();
        let [x0, y0, x1, y1] = crop.map(|x| x as f32);
        // Camera axes and sampler pixel coordinates (pixel centres at integers) are
        // both affine in the output pixel's (column, row).
        let affine = |col: f64, row: f64| {
            let world = crate::grid::pixel_centre_in_world(rect.c0, rect.q0, rf);
            let world = [world[0] + col * rf, world[1] - row * rf];
            let in_camera = k_from_world.transform(world);
            let at = world_from_base.transform(in_camera);
            [
                in_camera[0],
                in_camera[1],
                at[0] / rf - 0.5 - base.c0 as f64,
                -at[1] / rf - 0.5 - base.q0 as f64,
            ]
        };
        let origin = affine(0.0, 0.0);
        let (along, down) = (affine(1.0, 0.0), affine(0.0, 1.0));
        let d_col: [f32; 4] = std::array::from_fn(|i| (along[i] - origin[i]) as f32);
        let (bw, bh) = (base.width, base.height);
        let grid = super::rotate::Grid {
            width: bw,
            height: bh,
            sums: &base.sums,
            weights: &base.weights,
        };
        for row in 0..h {
            let start: [f32; 4] =
                std::array::from_fn(|i| (origin[i] + (down[i] - origin[i]) * row as f64) as f32);
            let map = super::rotate::RowMap {
                start,
                d_col,
                crop: [x0, y0, x1, y1],
            };
            super::rotate::rotate_row(
                &grid,
                &map,
                &mut value[row * w..(row + 1) * w],
                &mut valid[row * w..(row + 1) * w],
            );
        }
        PreparedFrame { rect, value, valid }
    }

    /// The base patch at factor `f`: the exact full-resolution patch at the coarse
    /// heading, downsampled. Where another heading's window reaches past it (the
    /// corners, a few centimetres) the rotated patch is invalid.
    fn base_at(&mut self, f: usize) -> Option<&Sampler> {
        if self.base.is_none() {
            let full = self.get(self.offsets.len() / 2, 1);
            let levels = super::downsample_query(&full.frame)
                .iter()
                .map(|(f, frame)| (*f, Sampler::new(frame)))
                .collect();
            self.base = Some(levels);
        }
        self.base
            .as_ref()?
            .iter()
            .find(|(factor, _)| *factor == f)
            .map(|(_, p)| p)
    }
}

/// A cached table: its camera, node step and window.
type CachedTable = (Camera, f64, [f64; 2], Rc<ProjectionTable>);

thread_local! {
    /// The last few tables: queries of one survey share a handful of cameras.
    static TABLES: std::cell::RefCell<Vec<CachedTable>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

/// The camera's ceiling-to-pixel table with nodes every `step_m`, cropped to the
/// matching window, from a small per-thread cache.
pub(super) fn cached_table(
    camera: &Camera,
    step_m: f64,
    window_m: [f64; 2],
) -> Rc<ProjectionTable> {
    TABLES.with(|cell| {
        let mut tables = cell.borrow_mut();
        if let Some((.., t)) = tables
            .iter()
            .find(|(c, s, w, _)| c == camera && *s == step_m && *w == window_m)
        {
            return t.clone();
        }
        let table = Rc::new(ProjectionTable::new(camera, step_m).cropped(window_m[0], window_m[1]));
        if tables.len() >= 4 {
            tables.remove(0);
        }
        tables.push((camera.clone(), step_m, window_m, table.clone()));
        table
    })
}

/// A patch prepared for bilinear sampling with validity: values times validity and
/// validity as `f32`, with a one-pixel invalid border so that every in-range sample has
/// its four neighbours.
struct Sampler {
    /// Global pixel of the padded grid's (0, 0).
    c0: i64,
    q0: i64,
    width: usize,
    height: usize,
    sums: Vec<f32>,
    weights: Vec<f32>,
}

impl Sampler {
    fn new(frame: &PreparedFrame) -> Sampler {
        let (w, h) = (frame.rect.width as usize, frame.rect.height as usize);
        let (pw, ph) = (w + 2, h + 2);
        let (mut sums, mut weights) = (vec![0.0f32; pw * ph], vec![0.0f32; pw * ph]);
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                if frame.valid.get(i) == Some(&1) {
                    let j = (row + 1) * pw + col + 1;
                    sums[j] = frame.value[i] as f32;
                    weights[j] = 1.0;
                }
            }
        }
        Sampler {
            c0: frame.rect.c0 - 1,
            q0: frame.rect.q0 - 1,
            width: pw,
            height: ph,
            sums,
            weights,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Lens};

    /// A patch rotated from the base at a coarse factor is close to the exact warp at
    /// that heading downsampled the same way.
    #[test]
    fn rotated_patches_match_exact_warps_downsampled() {
        let camera = Camera {
            id: "c".into(),
            intrinsics: Intrinsics::new(
                320,
                240,
                200.0,
                200.0,
                159.5,
                119.5,
                Lens::Pinhole([-0.05, 0.0, 0.0, 0.0, 0.0]),
            ),
            vehicle_from_camera: Pose2::new(0.2, 0.05, 0.0),
            ceiling_distance_m: 2.0,
        };
        // A smooth texture a few centimetres across, so that 4 cm pixels still see it.
        let mut image = GrayImage::new(320, 240);
        for v in 0..240 {
            for u in 0..320 {
                let (x, y) = (u as f32, v as f32);
                let value = 128.0
                    + 60.0 * (x * 0.11).sin() * (y * 0.07).cos()
                    + 30.0 * (0.05 * (x + y)).sin();
                image.set(u, v, value);
            }
        }
        let offsets: Vec<f64> = (-6..=6).map(|k| k as f64 * 0.0087).collect();
        let coarse = Pose2::new(4.0, -2.0, 0.6);
        let mut patches =
            QueryPatches::new(&image, &camera, coarse, &offsets, 0.01, 21, 2.0, [2.0, 1.5]);
        for k in [0, 3, 9, 12] {
            for f in [2usize, 4] {
                let rotated = patches.get(k, f);
                let exact = patches.get(k, 1);
                let reference = crate::refine::downsample_query(&exact.frame)
                    .into_iter()
                    .find(|(factor, _)| *factor == f)
                    .map(|(_, frame)| frame)
                    .expect("factor");
                let (rf, rr) = (&rotated.frame, &reference);
                let (mut both, mut either, mut diff) = (0usize, 0usize, 0.0f64);
                for row in 0..rr.rect.height as i64 {
                    for col in 0..rr.rect.width as i64 {
                        let (c, q) = (rr.rect.c0 + col, rr.rect.q0 + row);
                        let i = (row * rr.rect.width as i64 + col) as usize;
                        let (rc, rq) = (c - rf.rect.c0, q - rf.rect.q0);
                        let j = (rc >= 0
                            && rq >= 0
                            && rc < rf.rect.width as i64
                            && rq < rf.rect.height as i64)
                            .then(|| (rq * rf.rect.width as i64 + rc) as usize);
                        let a = rr.valid[i] != 0;
                        let b = j.is_some_and(|j| rf.valid[j] != 0);
                        either += (a || b) as usize;
                        if let (true, Some(j)) = (a && b, j) {
                            both += 1;
                            diff += (rr.value[i] as f64 - rf.value[j] as f64).abs();
                        }
                    }
                }
                assert!(
                    both as f64 >= 0.9 * either as f64,
                    "heading {k}, factor {f}: {both} of {either} pixels valid in both"
                );
                let mean = diff / both.max(1) as f64;
                assert!(
                    mean < 4.0,
                    "heading {k}, factor {f}: mean difference {mean:.2} grey levels"
                );
            }
        }
    }
}
