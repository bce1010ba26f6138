//! The simulated ceiling: a procedural albedo of blasted rock under shotcrete and mesh,
//! with cracks, rock bolts and bearing plates; or the pixels of a photograph laid over
//! the ceiling twice, turned against each other, through a blotchy mask, so that the
//! ceiling is self-similar without repeating itself exactly. A function of world position, so any point of any level can be sampled
//! at any resolution (and re-sampled as ground truth).

use crate::imageio::GrayImage;

use super::noise::{Seeds, hash, perlin_batch, unit, worley, worley_batch};

#[inline(always)]
fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Fades a detail of the given wavelength out as the sampling footprint approaches it,
/// so coarse sampling does not alias (a cheap stand-in for mip-mapping).
#[inline(always)]
fn band_limit(wavelength: f64, footprint: f64) -> f64 {
    1.0 - smoothstep(0.25, 0.6, footprint / wavelength)
}

/// A photograph used as ceiling albedo at `metres_per_pixel`: mirrored tiles of it,
/// and a second layer of them turned by [`PHOTO_TURN_RAD`], scaled and shifted, the two
/// mixed everywhere in proportions that wander over patches a few metres across (the
/// contrast kept). Mirrored tiles alone repeat exactly (every 2 tiles, and turned by
/// 180° about each tile corner), which a search wider than a tile would find; two
/// incommensurate lattices mixed never line up again.
#[derive(Clone, Debug)]
pub struct PhotoTexture {
    image: GrayImage,
    metres_per_pixel: f64,
    /// The photograph's mean value, 0–1.
    mean: f64,
    /// `PHOTO_TURN_RAD.sin_cos()`.
    turn_sin_cos: (f64, f64),
}

/// The second layer's turn, scale and shift (metres) against the first.
const PHOTO_TURN_RAD: f64 = 0.61;
const PHOTO_SCALE: f64 = 0.83;
const PHOTO_SHIFT_M: [f64; 2] = [3.1, 1.7];
/// The mask's patch size, metres.
const PHOTO_MASK_M: f64 = 2.5;
const PHOTO_MASK_SEED: u32 = 0x9e37;

impl PhotoTexture {
    pub fn new(image: GrayImage, metres_per_pixel: f64) -> PhotoTexture {
        let n = image.data.len().max(1) as f64;
        // On the scale `tiled` samples: `GrayImage::get` / 255.
        let mean = image.data.iter().map(|&v| v as f64).sum::<f64>() / n / 256.0 / 255.0;
        PhotoTexture {
            image,
            metres_per_pixel,
            mean,
            turn_sin_cos: PHOTO_TURN_RAD.sin_cos(),
        }
    }

    /// The photograph's albedo at `(x, y)`, with `wander` the mask's noise there
    /// (`perlin(PHOTO_MASK_SEED, x / PHOTO_MASK_M, y / PHOTO_MASK_M)`).
    fn sample(&self, x: f64, y: f64, wander: f64) -> f64 {
        let m = 0.5 + 0.3 * (1.5 * wander).clamp(-1.0, 1.0);
        let (s, c) = self.turn_sin_cos;
        let (tx, ty) = (
            (c * x - s * y) / PHOTO_SCALE + PHOTO_SHIFT_M[0],
            (s * x + c * y) / PHOTO_SCALE + PHOTO_SHIFT_M[1],
        );
        let mixed = self.tiled(x, y) * (1.0 - m) + self.tiled(tx, ty) * m;
        // Two uncorrelated layers mixed lose contrast by this factor: give it back.
        let gain = 1.0 / (m * m + (1.0 - m) * (1.0 - m)).sqrt();
        (self.mean + (mixed - self.mean) * gain).clamp(0.0, 1.0)
    }

    /// The photograph mirrored-tiled.
    fn tiled(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (self.image.width as f64, self.image.height as f64);
        let mirror = |t: f64, n: f64| {
            let period = 2.0 * n;
            let m = t.rem_euclid(period);
            if m < n { m } else { period - m }
        };
        let u = mirror(x / self.metres_per_pixel, w - 1.0);
        let v = mirror(-y / self.metres_per_pixel, h - 1.0);
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let (u0, v0) = (u0 as u32, v0 as u32);
        let (u1, v1) = (
            (u0 + 1).min(self.image.width - 1),
            (v0 + 1).min(self.image.height - 1),
        );
        let g = |a, b| self.image.get(a, b) as f64;
        let top = g(u0, v0) * (1.0 - fu) + g(u1, v0) * fu;
        let bottom = g(u0, v1) * (1.0 - fu) + g(u1, v1) * fu;
        (top * (1.0 - fv) + bottom * fv) / 255.0
    }
}

/// The height of the simulated ceiling's relief over metres, by default.
pub const DEFAULT_RELIEF_M: f64 = 0.03;

/// The albedo of one level's ceiling.
#[derive(Clone, Debug)]
pub struct Ceiling {
    seed: u32,
    photo: Option<PhotoTexture>,
    /// Survey marks painted on it.
    tags: Vec<super::markers::PaintedTag>,
    /// Where the photograph is sampled from: world `(x, y)` plus this.
    photo_shift: [f64; 2],
    /// A patch that looks different (fresh shotcrete over a fall of ground): inside
    /// `[x_min, y_min, x_max, y_max]` the surface is that of the other ceiling.
    changed: Option<([f64; 4], Box<Ceiling>)>,
    /// The relief's height as a multiple of the default (3 cm over metres, 8 mm over
    /// decimetres).
    relief_scale: f64,
    /// Standard deviation of a rock back's height (0: the smooth relief above instead):
    /// bumps from decimetres to metres across and the over-break steps of blast
    /// rounds, see [`Ceiling::with_rock`].
    rock_m: f64,
}

/// A rock back's bumps: (Perlin scale, metres; amplitude) from metres to decimetres.
const ROCK_OCTAVES: [(f64, f64); 4] = [(3.0, 1.0), (1.2, 0.7), (0.5, 0.45), (0.25, 0.25)];
/// Cells of this size (metres) each over-break by a height of their own: the steps a
/// blast round leaves where the next one's profile starts.
const ROUND_M: f64 = 3.5;
/// The over-break's amplitude beside the bumps' (uniform in ± this).
const OVERBREAK: f64 = 0.6;
/// The standard deviation of the unscaled sum of the octaves and the over-break, so
/// that a rock back's relief has the standard deviation it is asked for (measured over
/// a square kilometre of samples; `rock_relief_has_the_deviation_asked_for`).
const ROCK_RAW_STD: f64 = 0.544;

impl Ceiling {
    pub fn new(seed: u64, photo: Option<PhotoTexture>) -> Self {
        Self {
            seed: (seed ^ (seed >> 32)) as u32,
            photo,
            tags: Vec::new(),
            photo_shift: [0.0, 0.0],
            changed: None,
            relief_scale: 1.0,
            rock_m: 0.0,
        }
    }

    /// The ceiling as rock whose height varies with standard deviation `std_m`: bumps
    /// from a quarter of a metre to three metres across, and cells 3.5 m across, one a
    /// blast round, each over-broken by a height of its own, with sharp steps between
    /// them. It replaces the smooth relief; 0 leaves that as it is.
    pub fn with_rock(mut self, std_m: f64) -> Self {
        self.rock_m = std_m;
        self
    }

    /// A rock back's bounds: the most its height departs from the nominal plane, and
    /// the steepest slope of its bumps (the over-break's steps apart), from the bounds of
    /// one octave of [`super::noise::perlin`]: a height within ±1 (0.99 seen over two
    /// million samples) and a slope within 3.2 a lattice cell (2.8 seen).
    pub fn rock_bounds(&self) -> (f64, f64) {
        let k = self.rock_m / ROCK_RAW_STD;
        let reach: f64 = ROCK_OCTAVES.iter().map(|(_, a)| 1.05 * a).sum::<f64>() + OVERBREAK;
        let slope: f64 = ROCK_OCTAVES.iter().map(|(l, a)| 3.2 * a / l).sum();
        (reach * k, slope * k)
    }

    /// Whether the back is rock ([`Ceiling::with_rock`]), whose rays are followed to
    /// where they meet it.
    pub fn is_rock(&self) -> bool {
        self.rock_m > 0.0
    }

    /// The ceiling with its relief `relief_m` high over metres instead of 3 cm (the
    /// fine relief in proportion); 0 makes it the plane the mosaic assumes.
    pub fn with_relief(mut self, relief_m: f64) -> Self {
        self.relief_scale = relief_m / DEFAULT_RELIEF_M;
        self
    }

    /// The ceiling with a changed patch: inside `rect` (`[x_min, y_min, x_max, y_max]`)
    /// its surface is a different one (another seed; another part of the photo).
    pub fn with_changed_patch(mut self, rect: [f64; 4]) -> Self {
        let mut other = Ceiling::new(
            crate::rng::mix(self.seed as u64 ^ 0xc4a9_6e00),
            self.photo.clone(),
        );
        other.photo_shift = [17.3, 5.1];
        self.changed = Some((rect, Box::new(other)));
        self
    }

    /// The ceiling with survey marks painted on it.
    pub fn with_tags(mut self, tags: Vec<super::markers::PaintedTag>) -> Self {
        self.tags = tags;
        self
    }

    /// Height of the ceiling surface above its nominal plane (metres): the ceiling is
    /// only roughly planar.
    pub fn relief(&self, x: f64, y: f64) -> f64 {
        let mut out = [0.0];
        self.relief_batch(&[x], &[y], &mut out, &mut Vec::new());
        out[0]
    }

    /// [`Ceiling::relief`] at every `(xs[i], ys[i])`, into `out` (as long), with
    /// `noise` a buffer it reuses.
    pub fn relief_batch(&self, xs: &[f64], ys: &[f64], out: &mut [f64], noise: &mut Vec<f64>) {
        if self.rock_m > 0.0 {
            self.rock_batch(xs, ys, out, noise);
            return;
        }
        if self.relief_scale == 0.0 {
            out.fill(0.0);
            return;
        }
        let n = out.len();
        noise.resize(n, 0.0);
        perlin_batch(Seeds::One(self.seed ^ 0x51), xs, ys, 2.5, out);
        perlin_batch(Seeds::One(self.seed ^ 0x52), xs, ys, 0.6, noise);
        for (r, fine) in out.iter_mut().zip(noise.iter()) {
            *r = DEFAULT_RELIEF_M * self.relief_scale * *r + 0.008 * self.relief_scale * fine;
        }
    }

    /// A rock back's height at every `(xs[i], ys[i])` (see [`Ceiling::with_rock`]).
    fn rock_batch(&self, xs: &[f64], ys: &[f64], out: &mut [f64], noise: &mut Vec<f64>) {
        let n = out.len().min(xs.len()).min(ys.len());
        let out = &mut out[..n];
        noise.resize(n, 0.0);
        out.fill(0.0);
        for (k, &(scale, amplitude)) in ROCK_OCTAVES.iter().enumerate() {
            perlin_batch(
                Seeds::One(self.seed ^ (0x61 + k as u32)),
                xs,
                ys,
                scale,
                &mut noise[..n],
            );
            for (r, v) in out.iter_mut().zip(noise.iter()) {
                *r += amplitude * v;
            }
        }
        for (i, r) in out.iter_mut().enumerate() {
            let (_, _, id) = worley(self.seed ^ 0x71, xs[i] / ROUND_M, ys[i] / ROUND_M);
            *r += OVERBREAK * (2.0 * unit(id) - 1.0);
            *r *= self.rock_m / ROCK_RAW_STD;
        }
    }

    /// Albedo in `[0, 1]` at world `(x, y)`, band-limited for a sampling footprint of
    /// `footprint` metres.
    pub fn albedo(&self, x: f64, y: f64, footprint: f64) -> f64 {
        let mut out = [0.0];
        self.albedo_batch(
            &[x],
            &[y],
            &[footprint],
            &mut out,
            &mut AlbedoScratch::default(),
        );
        out[0]
    }

    /// [`Ceiling::albedo`] at every `(xs[i], ys[i])` for footprint `footprints[i]`, into
    /// `out` (all as long as `out`), with `scratch` the buffers it reuses.
    pub fn albedo_batch(
        &self,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
        out: &mut [f64],
        scratch: &mut AlbedoScratch,
    ) {
        let n = out.len().min(xs.len()).min(ys.len()).min(footprints.len());
        let (xs, ys, footprints, out) = (&xs[..n], &ys[..n], &footprints[..n], &mut out[..n]);
        self.surface_batch(xs, ys, footprints, out, scratch);
        if self.tags.is_empty() {
            return;
        }
        for i in 0..n {
            let (x, y, footprint, rock) = (xs[i], ys[i], footprints[i], out[i]);
            for tag in &self.tags {
                if let Some(a) = tag.albedo(x, y, footprint, || rock) {
                    out[i] = a;
                    break;
                }
            }
        }
    }

    /// The albedo of the rock and shotcrete (and the photo), without the marks.
    fn surface_batch(
        &self,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
        out: &mut [f64],
        scratch: &mut AlbedoScratch,
    ) {
        if let Some((r, other)) = &self.changed {
            let inside =
                |i: usize| xs[i] >= r[0] && xs[i] <= r[2] && ys[i] >= r[1] && ys[i] <= r[3];
            let n = out.len();
            let mut changed = Subset::default();
            changed.gather((0..n).filter(|&i| inside(i)), xs, ys, footprints);
            if !changed.indices.is_empty() {
                let mut kept = Subset::default();
                kept.gather((0..n).filter(|&i| !inside(i)), xs, ys, footprints);
                // The kept samples lie outside the patch: their batch is the plain one.
                for (part, ceiling) in [(&changed, &**other), (&kept, self)] {
                    let mut values = vec![0.0; part.indices.len()];
                    ceiling.surface_batch(
                        &part.xs,
                        &part.ys,
                        &part.footprints,
                        &mut values,
                        scratch,
                    );
                    for (&i, v) in part.indices.iter().zip(values) {
                        out[i] = v;
                    }
                }
                return;
            }
        }
        self.unchanged_surface_batch(xs, ys, footprints, out, scratch);
    }

    /// [`Ceiling::surface_batch`] away from the changed patch.
    fn unchanged_surface_batch(
        &self,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
        out: &mut [f64],
        scratch: &mut AlbedoScratch,
    ) {
        let n = out.len();
        if let Some(photo) = &self.photo {
            let shifted = &mut scratch.sub;
            shifted.xs.clear();
            shifted.ys.clear();
            shifted
                .xs
                .extend(xs.iter().map(|x| x + self.photo_shift[0]));
            shifted
                .ys
                .extend(ys.iter().map(|y| y + self.photo_shift[1]));
            let wander = &mut scratch.noise;
            wander.resize(n, 0.0);
            perlin_batch(
                Seeds::One(PHOTO_MASK_SEED),
                &shifted.xs,
                &shifted.ys,
                PHOTO_MASK_M,
                wander,
            );
            for i in 0..n {
                out[i] = photo.sample(shifted.xs[i], shifted.ys[i], wander[i]);
            }
            return;
        }
        crate::cpu::compiled_for_vectors(
            #[inline(always)]
            || self.procedural_batch(xs, ys, footprints, out, scratch),
        );
    }

    /// The procedural rock and shotcrete (inlined into [`crate::cpu::compiled_for_vectors`],
    /// whose instruction set its plain loops are vectorised for).
    #[inline(always)]
    fn procedural_batch(
        &self,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
        out: &mut [f64],
        scratch: &mut AlbedoScratch,
    ) {
        let n = out.len();
        let s = self.seed;
        scratch.noise.resize(n, 0.0);
        scratch.mask.resize(n, 0.0);
        // Shotcrete: multi-scale noise.
        out.fill(0.36);
        for (i, &(wavelength, amplitude)) in SHOTCRETE_OCTAVES.iter().enumerate() {
            if footprints
                .iter()
                .all(|&footprint| band_limit(wavelength, footprint) <= 0.0)
            {
                continue;
            }
            perlin_batch(
                Seeds::One(s.wrapping_add(i as u32 * 7919)),
                xs,
                ys,
                wavelength,
                &mut scratch.noise,
            );
            for ((a, &footprint), &noise) in
                out.iter_mut().zip(footprints).zip(scratch.noise.iter())
            {
                let k = band_limit(wavelength, footprint);
                if k > 0.0 {
                    *a += k * amplitude * noise;
                }
            }
        }
        // Blasted rock showing through: angular facets of varying albedo with dark joints,
        // the cells made irregular by domain warping, like broken rock faces.
        let rock = MaskedPair {
            mask: (s ^ 0x77, 4.0),
            edges: (-0.1, 0.35),
            pair: [(s ^ 0x55, 0.45), (s ^ 0x56, 0.45)],
        };
        if scratch.masked_pair(&rock, xs, ys, footprints) {
            let AlbedoScratch {
                noise,
                mask,
                sub,
                pair: warp,
                worley,
            } = &mut *scratch;
            let m = sub.indices.len();
            for k in 0..m {
                warp.xs[k] = sub.xs[k] + 0.12 * warp.xs[k];
                warp.ys[k] = sub.ys[k] + 0.12 * warp.ys[k];
            }
            worley.resize(m);
            worley_batch(
                s ^ 0x1234,
                &warp.xs,
                &warp.ys,
                0.32,
                &mut worley.f1,
                &mut worley.f2,
                &mut worley.id,
            );
            let facet_noise = &mut noise[..m];
            perlin_batch(
                Seeds::Each(&worley.id),
                &warp.xs,
                &warp.ys,
                0.1,
                facet_noise,
            );
            for (k, &j) in sub.indices.iter().enumerate() {
                let (f1, f2, id) = (worley.f1[k], worley.f2[k], worley.id[k]);
                let facet = (unit(id) - 0.5) * 0.26 + 0.05 * facet_noise[k];
                let joint = 1.0 - smoothstep(0.0, 0.1, f2 - f1);
                out[j] += mask[j] * (facet - 0.15 * joint * band_limit(0.03, footprints[j]));
            }
        }
        // Cracks: thin dark ridges of a noise field, only in places.
        let cracks = MaskedPair {
            mask: (s ^ 0x99, 5.0),
            edges: (0.0, 0.3),
            pair: [(s ^ 0xabc, 0.9), (s ^ 0xabd, 0.25)],
        };
        if scratch.masked_pair(&cracks, xs, ys, footprints) {
            let AlbedoScratch {
                mask, sub, pair, ..
            } = &*scratch;
            for (k, &j) in sub.indices.iter().enumerate() {
                let ridge = pair.xs[k] + 0.35 * pair.ys[k];
                let width = 0.02 + footprints[j] * 0.5;
                out[j] -= mask[j]
                    * 0.2
                    * (1.0 - smoothstep(0.0, width, ridge.abs()))
                    * (0.02 / width).min(1.0);
            }
        }
        // Welded mesh (0.1 m squares), covered by shotcrete in places.
        perlin_batch(Seeds::One(s ^ 0x3141), xs, ys, 1.7, &mut scratch.noise);
        for ((((a, &noise), &x), &y), &footprint) in out
            .iter_mut()
            .zip(scratch.noise.iter())
            .zip(xs)
            .zip(ys)
            .zip(footprints)
        {
            let mesh_mask = smoothstep(0.1, 0.5, noise);
            if mesh_mask > 0.0 {
                let to_wire = |t: f64| (t - 0.1 * (t / 0.1).round()).abs();
                let d = to_wire(x).min(to_wire(y));
                let blur = footprint.max(0.002);
                let line = 1.0 - smoothstep(0.002, 0.002 + blur, d);
                *a += mesh_mask * 0.14 * line * (0.006 / (0.004 + blur)).min(1.0);
            }
        }
        // Rock bolts with square bearing plates on a jittered pattern (neighbouring
        // samples mostly share a bolt's cell).
        let mut cell: Option<((i32, i32), Option<Bolt>)> = None;
        for j in 0..n {
            let (x, y) = (xs[j], ys[j]);
            let here = (
                (x / BOLT_SPACING_M[0]).floor() as i32,
                (y / BOLT_SPACING_M[1]).floor() as i32,
            );
            let bolt = match &cell {
                Some((at, bolt)) if *at == here => bolt,
                _ => &cell.insert((here, self.bolt_of_cell(here))).1,
            };
            if let Some(bolt) = bolt {
                out[j] = bolt.albedo(x, y, footprints[j], out[j]);
            }
            out[j] = out[j].clamp(0.02, 0.95);
        }
    }

    /// The bolt of one cell of the bolt pattern, if it has one.
    fn bolt_of_cell(&self, (cx, cy): (i32, i32)) -> Option<Bolt> {
        let [sx, sy] = BOLT_SPACING_M;
        let h = hash(self.seed ^ 0xb017, cx, cy);
        if unit(h) > 0.85 {
            return None;
        }
        let jx = (unit(hash(h, 1, 0)) - 0.5) * 0.5;
        let jy = (unit(hash(h, 0, 1)) - 0.5) * 0.5;
        let angle = unit(hash(h, 2, 2)) * std::f64::consts::FRAC_PI_2;
        Some(Bolt {
            centre: [(cx as f64 + 0.5) * sx + jx, (cy as f64 + 0.5) * sy + jy],
            sin_cos: angle.sin_cos(),
        })
    }
}

/// The shotcrete's noise octaves: wavelength and amplitude.
const SHOTCRETE_OCTAVES: [(f64, f64); 6] = [
    (3.0, 0.08),
    (1.0, 0.07),
    (0.35, 0.08),
    (0.12, 0.1),
    (0.04, 0.05),
    (0.016, 0.02),
];

/// The bolt pattern's cells, along x and y.
const BOLT_SPACING_M: [f64; 2] = [1.4, 1.2];

/// A rock bolt with its square bearing plate.
struct Bolt {
    centre: [f64; 2],
    /// Of the plate's turn.
    sin_cos: (f64, f64),
}

impl Bolt {
    /// The albedo at `(x, y)`, with `a` the rock's there.
    fn albedo(&self, x: f64, y: f64, footprint: f64, a: f64) -> f64 {
        let (s, c) = self.sin_cos;
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        let half = 0.075;
        let edge = (u.abs().max(v.abs()) - half) / footprint.max(0.004);
        if edge > 1.5 {
            // Outside the plate: a faint rust halo.
            let r = (dx * dx + dy * dy).sqrt();
            return a - 0.05 * (1.0 - smoothstep(half, half * 2.2, r));
        }
        let r = (u * u + v * v).sqrt();
        let dome = 0.72 - 1.2 * r; // domed plate catches more light in the centre
        let nut = 1.0 - smoothstep(0.014, 0.022, r);
        let plate = dome * (1.0 - nut) + 0.12 * nut;
        let inside = 1.0 - smoothstep(-0.5, 0.5, edge);
        let rim = (1.0 - (edge.abs() / 1.5).min(1.0)) * 0.15;
        a * (1.0 - inside) + plate * inside - rim
    }
}

/// The buffers [`Ceiling::albedo_batch`] reuses from one batch to the next.
#[derive(Debug, Default)]
pub struct AlbedoScratch {
    noise: Vec<f64>,
    mask: Vec<f64>,
    sub: Subset,
    /// The two noises of a [`MaskedPair`] at the samples in `sub`, in `xs` and `ys`.
    pair: Subset,
    worley: WorleyOut,
}

/// A layer of the ceiling that shows in places: where the smoothstep (`edges`) of noise
/// `mask` (seed, scale) is above 0, drawn from two noises `pair` there.
struct MaskedPair {
    mask: (u32, f64),
    edges: (f64, f64),
    pair: [(u32, f64); 2],
}

impl AlbedoScratch {
    /// `self.mask`: `layer`'s mask at every sample; the samples where it is above 0
    /// gathered into `self.sub`, and `layer`'s two noises of them into `self.pair`.
    /// Whether there are any.
    #[inline(always)]
    fn masked_pair(
        &mut self,
        layer: &MaskedPair,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
    ) -> bool {
        let (seed, scale) = layer.mask;
        perlin_batch(Seeds::One(seed), xs, ys, scale, &mut self.noise);
        let (e0, e1) = layer.edges;
        for (m, &noise) in self.mask.iter_mut().zip(self.noise.iter()) {
            *m = smoothstep(e0, e1, noise);
        }
        if !self.sub.gather_where(&self.mask, xs, ys, footprints) {
            return false;
        }
        let m = self.sub.indices.len();
        self.pair.xs.resize(m, 0.0);
        self.pair.ys.resize(m, 0.0);
        let [(seed_x, scale_x), (seed_y, scale_y)] = layer.pair;
        let sub = &self.sub;
        perlin_batch(
            Seeds::One(seed_x),
            &sub.xs,
            &sub.ys,
            scale_x,
            &mut self.pair.xs,
        );
        perlin_batch(
            Seeds::One(seed_y),
            &sub.xs,
            &sub.ys,
            scale_y,
            &mut self.pair.ys,
        );
        true
    }
}

/// Some samples of a batch: their indices and coordinates.
#[derive(Debug, Default)]
struct Subset {
    indices: Vec<usize>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    footprints: Vec<f64>,
}

impl Subset {
    /// Gathers the samples `indices` picks.
    fn gather(
        &mut self,
        indices: impl IntoIterator<Item = usize>,
        xs: &[f64],
        ys: &[f64],
        footprints: &[f64],
    ) {
        self.indices.clear();
        self.xs.clear();
        self.ys.clear();
        self.footprints.clear();
        for i in indices {
            self.indices.push(i);
            self.xs.push(xs[i]);
            self.ys.push(ys[i]);
            self.footprints.push(footprints[i]);
        }
    }

    /// Gathers the samples whose `mask` is above 0; whether there are any.
    fn gather_where(&mut self, mask: &[f64], xs: &[f64], ys: &[f64], footprints: &[f64]) -> bool {
        self.gather(
            (0..mask.len()).filter(|&i| mask[i] > 0.0),
            xs,
            ys,
            footprints,
        );
        !self.indices.is_empty()
    }
}

#[derive(Debug, Default)]
struct WorleyOut {
    f1: Vec<f64>,
    f2: Vec<f64>,
    id: Vec<u32>,
}

impl WorleyOut {
    fn resize(&mut self, n: usize) {
        self.f1.resize(n, 0.0);
        self.f2.resize(n, 0.0);
        self.id.resize(n, 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_relief_scales_and_a_flat_ceiling_is_the_plane() {
        let rough = Ceiling::new(7, None);
        let halved = Ceiling::new(7, None).with_relief(DEFAULT_RELIEF_M / 2.0);
        let flat = Ceiling::new(7, None).with_relief(0.0);
        let mut largest = 0.0f64;
        for i in 0..400 {
            let (x, y) = (i as f64 * 0.13, (i % 7) as f64 * 0.3 - 1.0);
            let r = rough.relief(x, y);
            largest = largest.max(r.abs());
            assert!((halved.relief(x, y) - r / 2.0).abs() < 1e-12);
            assert_eq!(flat.relief(x, y), 0.0);
        }
        assert!(largest > 0.005 && largest < 0.05, "{largest}");
    }

    #[test]
    fn rock_relief_has_the_deviation_asked_for() {
        let rock = Ceiling::new(7, None).with_rock(0.05);
        let (mut sum, mut sq, mut n) = (0.0, 0.0, 0.0);
        let mut steepest = 0.0f64;
        for i in 0..1000 {
            for j in 0..100 {
                let (x, y) = (i as f64 * 0.97 + 0.3, j as f64 * 1.03 - 50.0);
                let z = rock.relief(x, y);
                sum += z;
                sq += z * z;
                n += 1.0;
                steepest = steepest.max((rock.relief(x + 0.01, y) - z).abs() / 0.01);
            }
        }
        let mean = sum / n;
        let std = (sq / n - mean * mean).sqrt();
        assert!((std - 0.05).abs() < 0.004, "{std}");
        assert!(mean.abs() < 0.005, "{mean}");
        // Steps where one round's over-break meets the next, bumps elsewhere.
        assert!(steepest > 1.0, "{steepest}");
        assert!(Ceiling::new(7, None).with_rock(0.0).relief(1.0, 2.0) != 0.0);
    }

    #[test]
    fn albedo_is_bounded_and_varied() {
        let c = Ceiling::new(7, None);
        let (mut lo, mut hi, mut sum) = (1.0f64, 0.0f64, 0.0);
        let n = 10_000;
        for i in 0..n {
            let (x, y) = ((i % 100) as f64 * 0.037, (i / 100) as f64 * 0.041);
            let a = c.albedo(x, y, 0.01);
            lo = lo.min(a);
            hi = hi.max(a);
            sum += a;
        }
        assert!(lo >= 0.02 && hi <= 0.95);
        assert!(hi - lo > 0.3, "texture has contrast: {lo}..{hi}");
        let mean = sum / n as f64;
        assert!((0.2..0.6).contains(&mean), "{mean}");
    }
}
