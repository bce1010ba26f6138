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

    /// Each ray's first meeting with a rock back, as its height over the nominal plane
    /// `h` away (in `depths`, for [`RowSamples::meet_back`]). A ray is marched up from
    /// below the lowest the back can be, each step as long as the back's steepest slope
    /// allows without passing it (or, within [`SECANT_WITHIN_M`], the secant's step
    /// where that is longer), to within [`RAY_TOLERANCE_M`] below it; a step that passes
    /// the back (a secant's, or one across an over-break's step, where the height jumps)
    /// is bisected back to it.
    fn march_to_rock(&mut self, ceiling: &Ceiling, world_from_camera: &Pose2, h: f64) {
        let (reach, slope) = ceiling.rock_bounds();
        let n = self.rays.len();
        let mut depth = vec![h - reach; n];
        let mut below = depth.clone();
        let mut below_f = vec![f64::NEG_INFINITY; n];
        let mut above = vec![f64::INFINITY; n];
        let mut active: Vec<usize> = (0..n).collect();
        let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..RAY_STEPS {
            if active.is_empty() {
                break;
            }
            xs.clear();
            ys.clear();
            for &k in &active {
                let [xn, yn, _] = self.rays[k];
                let p = world_from_camera.transform([depth[k] * xn as f64, depth[k] * yn as f64]);
                xs.push(p[0]);
                ys.push(p[1]);
            }
            zs.resize(active.len(), 0.0);
            ceiling.relief_batch(&xs, &ys, &mut zs, &mut self.noise);
            let mut still = 0;
            for j in 0..active.len() {
                let k = active[j];
                let f = depth[k] - h - zs[j];
                if above[k].is_finite() || f > 0.0 {
                    // Across a step: bisect between the last depth below and this one.
                    if f > 0.0 {
                        above[k] = depth[k];
                    } else {
                        below[k] = depth[k];
                        below_f[k] = f;
                    }
                    if above[k] - below[k] < RAY_TOLERANCE_M {
                        depth[k] = above[k];
                        continue;
                    }
                    depth[k] = 0.5 * (below[k] + above[k]);
                } else if f > -RAY_TOLERANCE_M {
                    continue;
                } else {
                    let [xn, yn, _] = self.rays[k];
                    let safe = -f / (1.0 + slope * (xn as f64).hypot(yn as f64));
                    // Within a centimetre, the secant through the last two depths below
                    // where it reaches further (a step past the back is bisected back).
                    let (d0, f0) = (below[k], below_f[k]);
                    let secant = if f > -SECANT_WITHIN_M && f > f0 {
                        -f * (depth[k] - d0) / (f - f0)
                    } else {
                        0.0
                    };
                    below[k] = depth[k];
                    below_f[k] = f;
                    depth[k] += safe.max(secant);
                }
                active[still] = k;
                still += 1;
            }
            active.truncate(still);
        }
        for (z, d) in self.depths.iter_mut().zip(&depth) {
            *z = d - h;
        }
    }
}

/// How close below a rock back a ray's march stops (metres along the camera's axis).
const RAY_TOLERANCE_M: f64 = 1e-4;

/// How close below a rock back a ray's march takes secant steps (metres).
const SECANT_WITHIN_M: f64 = 0.01;

/// The most steps a ray is marched to a rock back (under 10 cm of rock a ray takes
/// about 14 on average over a wide lens's field, one on the axis).
const RAY_STEPS: usize = 200;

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
        row.footprints.resize(n, 0.0);
        if scene.ceiling.is_rock() {
            row.march_to_rock(scene.ceiling, &world_from_camera, h);
        } else {
            scene
                .ceiling
                .relief_batch(&row.xs, &row.ys, &mut row.depths, &mut row.noise);
        }
        row.meet_back(&world_from_camera, h);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Where a ray first meets the back, by a march of tenth-millimetre steps and a
    /// bisection: slow and plainly right.
    fn first_meeting(ceiling: &Ceiling, world_from_camera: &Pose2, h: f64, ray: [f32; 3]) -> f64 {
        let (reach, _) = ceiling.rock_bounds();
        let [xn, yn, _] = ray.map(f64::from);
        let below = |d: f64| {
            let p = world_from_camera.transform([d * xn, d * yn]);
            d < h + ceiling.relief(p[0], p[1])
        };
        let mut lo = h - reach;
        while below(lo + 1e-4) {
            lo += 1e-4;
        }
        let mut hi = lo + 1e-4;
        for _ in 0..20 {
            let mid = 0.5 * (lo + hi);
            if below(mid) { lo = mid } else { hi = mid }
        }
        hi
    }

    #[test]
    fn a_ray_is_marched_to_where_it_first_meets_a_rock_back() {
        let ceiling = Ceiling::new(1, None).with_rock(0.10);
        let h = 2.5;
        let mut rng = Rng::new(7);
        let mut row = RowSamples::default();
        for _ in 0..400 {
            let (tx, ty) = (2.6 * rng.uniform() - 1.3, 2.0 * rng.uniform() - 1.0);
            row.rays.push([tx as f32, ty as f32, 0.0]);
        }
        let n = row.rays.len();
        row.depths.resize(n, 0.0);
        let world_from_camera = Pose2::new(13.7, 0.4, 0.3);
        row.march_to_rock(&ceiling, &world_from_camera, h);
        let mut off = 0;
        for (ray, z) in row.rays.iter().zip(&row.depths) {
            let truth = first_meeting(&ceiling, &world_from_camera, h, *ray);
            if (h + z - truth).abs() > 2.0 * RAY_TOLERANCE_M {
                off += 1;
            }
        }
        // A ray that grazes a bump's crest within a tenth of a millimetre may be told
        // apart differently by the two; no more than one in a hundred (the fixed-point
        // steps this march replaced left 54 of these 400 further off).
        assert!(off <= n / 100, "{off} of {n} rays off their first meeting");
    }
}
