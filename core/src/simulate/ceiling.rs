//! The simulated ceiling: a procedural albedo of blasted rock under shotcrete and mesh,
//! with cracks, rock bolts and bearing plates; or the pixels of a photograph laid over
//! the ceiling twice, turned against each other, through a blotchy mask, so that the
//! ceiling is self-similar without repeating itself exactly. A function of world position, so any point of any level can be sampled
//! at any resolution (and re-sampled as ground truth).

use crate::imageio::GrayImage;

/// Integer hash of a lattice cell, well mixed.
#[inline]
fn hash(seed: u32, ix: i32, iy: i32) -> u32 {
    let mut h =
        seed ^ (ix as u32).wrapping_mul(0x27d4_eb2d) ^ (iy as u32).wrapping_mul(0x1656_67b1);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h
}

#[inline]
fn unit(h: u32) -> f64 {
    h as f64 * (1.0 / 4_294_967_296.0)
}

const GRADIENTS: [[f64; 2]; 8] = [
    [1.0, 0.0],
    [-1.0, 0.0],
    [0.0, 1.0],
    [0.0, -1.0],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [
        -std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
    [
        -std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
];

/// 2-D gradient noise in about `[-1, 1]`, one lattice cell per unit.
#[inline]
pub fn perlin(seed: u32, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i32, y0 as i32);
    let dot = |cx: i32, cy: i32, dx: f64, dy: f64| {
        let g = GRADIENTS[(hash(seed, cx, cy) & 7) as usize];
        g[0] * dx + g[1] * dy
    };
    let fade = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (u, v) = (fade(fx), fade(fy));
    let n00 = dot(ix, iy, fx, fy);
    let n10 = dot(ix + 1, iy, fx - 1.0, fy);
    let n01 = dot(ix, iy + 1, fx, fy - 1.0);
    let n11 = dot(ix + 1, iy + 1, fx - 1.0, fy - 1.0);
    let a = n00 + u * (n10 - n00);
    let b = n01 + u * (n11 - n01);
    1.4 * (a + v * (b - a))
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Fades a detail of the given wavelength out as the sampling footprint approaches it,
/// so coarse sampling does not alias (a cheap stand-in for mip-mapping).
#[inline]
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
}

/// The second layer's turn, scale and shift (metres) against the first.
const PHOTO_TURN_RAD: f64 = 0.61;
const PHOTO_SCALE: f64 = 0.83;
const PHOTO_SHIFT_M: [f64; 2] = [3.1, 1.7];
/// The mask's patch size, metres.
const PHOTO_MASK_M: f64 = 2.5;

impl PhotoTexture {
    pub fn new(image: GrayImage, metres_per_pixel: f64) -> PhotoTexture {
        let n = image.data.len().max(1) as f64;
        // On the scale `tiled` samples: `GrayImage::get` / 255.
        let mean = image.data.iter().map(|&v| v as f64).sum::<f64>() / n / 256.0 / 255.0;
        PhotoTexture {
            image,
            metres_per_pixel,
            mean,
        }
    }

    fn sample(&self, x: f64, y: f64) -> f64 {
        let wander = perlin(0x9e37, x / PHOTO_MASK_M, y / PHOTO_MASK_M);
        let m = 0.5 + 0.3 * (1.5 * wander).clamp(-1.0, 1.0);
        let (s, c) = PHOTO_TURN_RAD.sin_cos();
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
}

impl Ceiling {
    pub fn new(seed: u64, photo: Option<PhotoTexture>) -> Self {
        Self {
            seed: (seed ^ (seed >> 32)) as u32,
            photo,
            tags: Vec::new(),
            photo_shift: [0.0, 0.0],
            changed: None,
            relief_scale: 1.0,
        }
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
    #[inline]
    pub fn relief(&self, x: f64, y: f64) -> f64 {
        if self.relief_scale == 0.0 {
            return 0.0;
        }
        DEFAULT_RELIEF_M * self.relief_scale * perlin(self.seed ^ 0x51, x / 2.5, y / 2.5)
            + 0.008 * self.relief_scale * perlin(self.seed ^ 0x52, x / 0.6, y / 0.6)
    }

    /// Albedo in `[0, 1]` at world `(x, y)`, band-limited for a sampling footprint of
    /// `footprint` metres.
    pub fn albedo(&self, x: f64, y: f64, footprint: f64) -> f64 {
        for tag in &self.tags {
            if let Some(a) = tag.albedo(x, y, footprint, || self.surface(x, y, footprint)) {
                return a;
            }
        }
        self.surface(x, y, footprint)
    }

    /// The albedo of the rock and shotcrete (and the photo), without the marks.
    fn surface(&self, x: f64, y: f64, footprint: f64) -> f64 {
        if let Some((r, other)) = &self.changed
            && x >= r[0]
            && x <= r[2]
            && y >= r[1]
            && y <= r[3]
        {
            return other.surface(x, y, footprint);
        }
        if let Some(photo) = &self.photo {
            return photo.sample(x + self.photo_shift[0], y + self.photo_shift[1]);
        }
        let s = self.seed;
        // Shotcrete: multi-scale noise.
        let mut a = 0.36;
        let octaves = [
            (3.0, 0.08),
            (1.0, 0.07),
            (0.35, 0.08),
            (0.12, 0.1),
            (0.04, 0.05),
            (0.016, 0.02),
        ];
        for (i, &(wavelength, amplitude)) in octaves.iter().enumerate() {
            let k = band_limit(wavelength, footprint);
            if k > 0.0 {
                a += k
                    * amplitude
                    * perlin(
                        s.wrapping_add(i as u32 * 7919),
                        x / wavelength,
                        y / wavelength,
                    );
            }
        }
        // Blasted rock showing through: angular facets of varying albedo with dark joints.
        let rock = smoothstep(-0.1, 0.35, perlin(s ^ 0x77, x / 4.0, y / 4.0));
        if rock > 0.0 {
            // Domain warping makes the cells irregular, like broken rock faces.
            let wx = x + 0.12 * perlin(s ^ 0x55, x / 0.45, y / 0.45);
            let wy = y + 0.12 * perlin(s ^ 0x56, x / 0.45, y / 0.45);
            let (f1, f2, id) = worley(s ^ 0x1234, wx / 0.32, wy / 0.32);
            let facet = (unit(id) - 0.5) * 0.26 + 0.05 * perlin(id, wx / 0.1, wy / 0.1);
            let joint = 1.0 - smoothstep(0.0, 0.1, f2 - f1);
            a += rock * (facet - 0.15 * joint * band_limit(0.03, footprint));
        }
        // Cracks: thin dark ridges of a noise field, only in places.
        let crack_mask = smoothstep(0.0, 0.3, perlin(s ^ 0x99, x / 5.0, y / 5.0));
        if crack_mask > 0.0 {
            let n =
                perlin(s ^ 0xabc, x / 0.9, y / 0.9) + 0.35 * perlin(s ^ 0xabd, x / 0.25, y / 0.25);
            let width = 0.02 + footprint * 0.5;
            a -= crack_mask
                * 0.2
                * (1.0 - smoothstep(0.0, width, n.abs()))
                * (0.02 / width).min(1.0);
        }
        // Welded mesh (0.1 m squares), covered by shotcrete in places.
        let mesh_mask = smoothstep(0.1, 0.5, perlin(s ^ 0x3141, x / 1.7, y / 1.7));
        if mesh_mask > 0.0 {
            let to_wire = |t: f64| (t - 0.1 * (t / 0.1).round()).abs();
            let d = to_wire(x).min(to_wire(y));
            let blur = footprint.max(0.002);
            let line = 1.0 - smoothstep(0.002, 0.002 + blur, d);
            a += mesh_mask * 0.14 * line * (0.006 / (0.004 + blur)).min(1.0);
        }
        // Rock bolts with square bearing plates on a jittered pattern.
        a = self.bolt(x, y, footprint, a);
        a.clamp(0.02, 0.95)
    }

    fn bolt(&self, x: f64, y: f64, footprint: f64, a: f64) -> f64 {
        let (sx, sy) = (1.4, 1.2);
        let (cx, cy) = ((x / sx).floor() as i32, (y / sy).floor() as i32);
        let h = hash(self.seed ^ 0xb017, cx, cy);
        if unit(h) > 0.85 {
            return a;
        }
        let jx = (unit(hash(h, 1, 0)) - 0.5) * 0.5;
        let jy = (unit(hash(h, 0, 1)) - 0.5) * 0.5;
        let (bx, by) = ((cx as f64 + 0.5) * sx + jx, (cy as f64 + 0.5) * sy + jy);
        let angle = unit(hash(h, 2, 2)) * std::f64::consts::FRAC_PI_2;
        let (s, c) = angle.sin_cos();
        let (dx, dy) = (x - bx, y - by);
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

/// Cellular noise: distances to the nearest and second-nearest feature points and the
/// hash of the nearest cell.
fn worley(seed: u32, x: f64, y: f64) -> (f64, f64, u32) {
    let (ix, iy) = (x.floor() as i32, y.floor() as i32);
    let (mut f1, mut f2, mut id) = (f64::MAX, f64::MAX, 0);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (cx, cy) = (ix + dx, iy + dy);
            let h = hash(seed, cx, cy);
            let px = cx as f64 + unit(h);
            let py = cy as f64 + unit(hash(h, 5, 9));
            let d = ((px - x).powi(2) + (py - y).powi(2)).sqrt();
            if d < f1 {
                f2 = f1;
                f1 = d;
                id = h;
            } else if d < f2 {
                f2 = d;
            }
        }
    }
    (f1, f2, id)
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
