//! Renders camera frames of the simulated ceiling through the camera model: lens
//! distortion, the vehicle lamp's falloff, vignetting, darker central rows, the cable
//! run and its shadow (which moves with the lamp), exposure and sensor noise.

use super::ceiling::{AlbedoScratch, Ceiling};
use super::mine::GallerySpec;
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::rng::Rng;

/// Per-pixel rays of a camera, computed once: normalised undistorted direction, the
/// pixel's footprint on a ceiling at unit distance, and the lens's vignetting there.
pub struct RayTable {
    pub width: usize,
    pub height: usize,
    rays: Vec<Option<[f32; 3]>>,
    vignette: Vec<f64>,
}

impl RayTable {
    pub fn new(camera: &Camera) -> RayTable {
        let k = &camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rays = vec![None; w * h];
        for v in 0..h {
            for u in 0..w {
                let here = k.unproject([u as f64, v as f64]);
                let next = k
                    .unproject([u as f64 + 1.0, v as f64])
                    .or_else(|| k.unproject([u as f64 - 1.0, v as f64]));
                if let (Some(a), Some(b)) = (here, next) {
                    let footprint = (a[0] - b[0]).hypot(a[1] - b[1]);
                    rays[v * w + u] = Some([a[0] as f32, a[1] as f32, footprint as f32]);
                }
            }
        }
        let vignette = rays
            .iter()
            .map(|ray| match ray {
                Some([xn, yn, _]) => {
                    let (xn, yn) = (*xn as f64, *yn as f64);
                    (1.0 / (1.0 + xn * xn + yn * yn)).powf(0.75)
                }
                None => 0.0,
            })
            .collect();
        RayTable {
            width: w,
            height: h,
            rays,
            vignette,
        }
    }
}

/// The lighting and sensor of one run.
#[derive(Clone, Debug)]
pub struct Exposure {
    /// Lamp position in the vehicle frame (forward, left), metres.
    pub lamp_in_vehicle: [f64; 2],
    /// How far below the camera the lamp sits.
    pub lamp_drop_m: f64,
    pub gain: f64,
    /// Depth of the darker band across the central image rows (0 = none).
    pub central_rows_dark: f64,
    pub read_noise_dn: f64,
    pub shot_noise: f64,
    /// Frame-to-frame exposure flicker (relative sigma).
    pub flicker: f64,
}

/// A cable hung below the ceiling along a gallery.
#[derive(Clone, Debug)]
pub struct Cable {
    pub gallery: GallerySpec,
    /// Lateral offset from the centreline (left positive).
    pub lateral_m: f64,
    pub depth_m: f64,
    pub radius_m: f64,
}

/// What the renderer needs of one level.
pub struct Scene<'a> {
    pub ceiling: &'a Ceiling,
    pub galleries: Vec<&'a GallerySpec>,
    pub cables: Vec<Cable>,
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A gallery's centreline as the renderer measures against it.
struct Centreline {
    a: [f64; 2],
    direction: [f64; 2],
    length: f64,
}

impl Centreline {
    fn of(g: &GallerySpec) -> Centreline {
        Centreline {
            a: g.a,
            direction: g.direction(),
            length: g.length(),
        }
    }

    /// [`GallerySpec::local`].
    #[inline]
    fn local(&self, p: [f64; 2]) -> (f64, f64) {
        let d = self.direction;
        let (dx, dy) = (p[0] - self.a[0], p[1] - self.a[1]);
        (dx * d[0] + dy * d[1], -dx * d[1] + dy * d[0])
    }
}

/// The scene's galleries and cables measured once for a frame with its lamp at `lamp`.
struct Lighting<'a> {
    galleries: Vec<(Centreline, f64)>,
    /// Each cable's centreline, the lamp's lateral offset from it, and the cable.
    cables: Vec<(Centreline, f64, &'a Cable)>,
}

impl<'a> Lighting<'a> {
    fn new(scene: &'a Scene, lamp: [f64; 2]) -> Lighting<'a> {
        Lighting {
            galleries: scene
                .galleries
                .iter()
                .map(|g| (Centreline::of(g), g.width_m))
                .collect(),
            cables: scene
                .cables
                .iter()
                .map(|c| {
                    let centreline = Centreline::of(&c.gallery);
                    let (_, lamp_lateral) = centreline.local(lamp);
                    (centreline, lamp_lateral, c)
                })
                .collect(),
        }
    }

    /// 1 inside a gallery, falling towards the walls and the dead ends.
    fn gallery_light(&self, p: [f64; 2]) -> f64 {
        let mut best: f64 = 0.0;
        for (g, width_m) in &self.galleries {
            let (along, lateral) = g.local(p);
            let half = width_m / 2.0;
            let beyond_end = (-along).max(along - g.length).max(0.0);
            let side = 1.0 - smoothstep(half - 0.4, half + 0.5, lateral.abs());
            let end = 1.0 - smoothstep(half * 0.0, 0.9, beyond_end);
            best = best.max(side * end);
        }
        0.06 + 0.94 * best
    }

    /// Fraction of lamp light reaching ceiling point `p` past the cables.
    fn cable_shadow(&self, p: [f64; 2], lamp_depth: f64) -> f64 {
        let mut light: f64 = 1.0;
        for (g, lamp_lateral, c) in &self.cables {
            let (along, lateral) = g.local(p);
            if along < 0.0 || along > g.length {
                continue;
            }
            let k = lamp_depth / (lamp_depth - c.depth_m);
            let shadow_centre = lamp_lateral + (c.lateral_m - lamp_lateral) * k;
            let half = c.radius_m * k + 0.015; // umbra plus penumbra from the lamp's size
            let d = (lateral - shadow_centre).abs();
            light = light.min(1.0 - 0.6 * (1.0 - smoothstep(half * 0.5, half * 1.5, d)));
        }
        light
    }

    /// Coverage of a pixel by a cable (0..1), given the ray's points at each cable depth.
    fn cable_cover(&self, ray_point_at: impl Fn(f64) -> [f64; 2], footprint_per_m: f64) -> f64 {
        let mut cover: f64 = 0.0;
        for (g, _, c) in &self.cables {
            let q = ray_point_at(c.depth_m);
            let (along, lateral) = g.local(q);
            if along < 0.0 || along > g.length {
                continue;
            }
            let fp = footprint_per_m.max(1e-4);
            let d = (lateral - c.lateral_m).abs();
            cover = cover.max(1.0 - smoothstep(c.radius_m - fp * 0.5, c.radius_m + fp * 0.5, d));
        }
        cover
    }
}

/// One row's samples of the back: the pixels with a ray, and where they meet it.
#[derive(Default)]
struct RowSamples {
    pixels: Vec<usize>,
    /// Each pixel's ray (as in the [`RayTable`]).
    rays: Vec<[f32; 3]>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    depths: Vec<f64>,
    footprints: Vec<f64>,
    albedo: Vec<f64>,
    /// Each pixel's value before the sensor's noise, and that noise's sigma.
    values: Vec<(f64, f64)>,
    noise: Vec<f64>,
    scratch: AlbedoScratch,
}

impl RowSamples {
    /// Each ray's point on the back `h` plus its relief (in `depths`) from the camera:
    /// `xs`, `ys` and `depths` become where it meets it, and the footprint there.
    fn meet_back(&mut self, world_from_camera: &Pose2, h: f64) {
        for k in 0..self.rays.len() {
            let [xn, yn, fp] = self.rays[k];
            let depth = h + self.depths[k];
            let p = world_from_camera.transform([depth * xn as f64, depth * yn as f64]);
            self.depths[k] = depth;
            self.xs[k] = p[0];
            self.ys[k] = p[1];
            self.footprints[k] = fp as f64 * depth;
        }
    }
}

/// Steps a ray is followed to where it meets a rock back, after the first at the
/// nominal plane (each brings the point closer by the slope times the ray's; four leave
/// well under a tenth of a millimetre at a frame's edge).
const RAY_STEPS: usize = 4;

/// Renders one 8-bit frame of a camera on a vehicle at `world_from_vehicle`.
pub fn render_frame(
    camera: &Camera,
    rays: &RayTable,
    scene: &Scene,
    world_from_vehicle: &Pose2,
    exposure: &Exposure,
    rng: &mut Rng,
) -> Vec<u8> {
    let world_from_camera = *world_from_vehicle * camera.vehicle_from_camera;
    let h = camera.ceiling_distance_m;
    let lamp = world_from_vehicle.transform(exposure.lamp_in_vehicle);
    let cy = camera.intrinsics.cy;
    let band = 0.13 * rays.height as f64;
    let gain = exposure.gain * (1.0 + exposure.flicker * rng.normal());
    let lighting = Lighting::new(scene, lamp);
    let mut row = RowSamples::default();
    let mut out = vec![0u8; rays.width * rays.height];
    for v in 0..rays.height {
        let row_dark = 1.0 - exposure.central_rows_dark * (-((v as f64 - cy) / band).powi(2)).exp();
        // Where each ray meets the back: its nominal plane, then the relief there.
        row.pixels.clear();
        row.rays.clear();
        row.xs.clear();
        row.ys.clear();
        for u in 0..rays.width {
            let i = v * rays.width + u;
            if let Some(ray @ [xn, yn, _]) = rays.rays[i] {
                let nominal = world_from_camera.transform([h * xn as f64, h * yn as f64]);
                row.pixels.push(i);
                row.rays.push(ray);
                row.xs.push(nominal[0]);
                row.ys.push(nominal[1]);
            }
        }
        let n = row.pixels.len();
        row.depths.resize(n, 0.0);
        scene
            .ceiling
            .relief_batch(&row.xs, &row.ys, &mut row.depths, &mut row.noise);
        row.footprints.resize(n, 0.0);
        row.meet_back(&world_from_camera, h);
        if scene.ceiling.is_rock() {
            // A rock back's slopes move the point a ray meets: follow the ray to it.
            for _ in 0..RAY_STEPS {
                scene
                    .ceiling
                    .relief_batch(&row.xs, &row.ys, &mut row.depths, &mut row.noise);
                row.meet_back(&world_from_camera, h);
            }
        }
        row.albedo.resize(n, 0.0);
        row.values.resize(n, (0.0, 0.0));
        scene.ceiling.albedo_batch(
            &row.xs,
            &row.ys,
            &row.footprints,
            &mut row.albedo,
            &mut row.scratch,
        );
        for k in 0..n {
            let i = row.pixels[k];
            let [xn, yn, fp] = row.rays[k].map(f64::from);
            let (p, depth, albedo) = ([row.xs[k], row.ys[k]], row.depths[k], row.albedo[k]);
            let lamp_depth = depth + exposure.lamp_drop_m;
            let horizontal = (p[0] - lamp[0]).hypot(p[1] - lamp[1]);
            let irradiance = (lamp_depth / horizontal.hypot(lamp_depth)).powi(2);
            let lit = albedo
                * irradiance
                * lighting.gallery_light(p)
                * lighting.cable_shadow(p, lamp_depth)
                + 0.01;
            let vignette = rays.vignette[i];
            let mut signal = lit;
            let cover = lighting.cable_cover(
                |d| world_from_camera.transform([(h - d) * xn, (h - d) * yn]),
                fp * h,
            );
            if cover > 0.0 {
                signal = signal * (1.0 - cover) + cover * 0.05 * irradiance.sqrt();
            }
            let value = 255.0
                * (gain * signal * vignette * row_dark)
                    .max(0.0)
                    .powf(1.0 / 1.4);
            let sigma = (exposure.read_noise_dn.powi(2) + exposure.shot_noise * value).sqrt();
            row.values[k] = (value, sigma);
        }
        // The sensor's noise apart, in the pixels' order (one noise stream), so that the
        // loop above runs its pixels independently of each other.
        for (&i, &(value, sigma)) in row.pixels.iter().zip(&row.values) {
            out[i] = (value + sigma * rng.normal()).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}
