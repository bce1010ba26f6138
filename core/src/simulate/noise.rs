//! The simulator's noise functions: a lattice hash, 2-D gradient (Perlin) noise and
//! cellular (Worley) noise, one sample at a time and in batches. The batches run the
//! same operations in the same order as the single samples, four lanes at a time where
//! the processor has AVX2 ([`super::noise_simd`]), so a rendered frame has the same
//! bytes whichever path drew it.

/// Integer hash of a lattice cell, well mixed.
#[inline]
pub(super) fn hash(seed: u32, ix: i32, iy: i32) -> u32 {
    let mut h = seed ^ (ix as u32).wrapping_mul(HASH_X) ^ (iy as u32).wrapping_mul(HASH_Y);
    h ^= h >> 15;
    h = h.wrapping_mul(HASH_MIX_1);
    h ^= h >> 12;
    h = h.wrapping_mul(HASH_MIX_2);
    h ^= h >> 15;
    h
}

pub(super) const HASH_X: u32 = 0x27d4_eb2d;
pub(super) const HASH_Y: u32 = 0x1656_67b1;
pub(super) const HASH_MIX_1: u32 = 0x2c1b_3c6d;
pub(super) const HASH_MIX_2: u32 = 0x297a_2d39;

/// A hash as a number in `[0, 1)`.
#[inline]
pub(super) fn unit(h: u32) -> f64 {
    h as f64 * (1.0 / 4_294_967_296.0)
}

const D: f64 = std::f64::consts::FRAC_1_SQRT_2;
/// The eight gradients, by `hash & 7`: x components, then y components.
pub(super) const GRADIENT_X: [f64; 8] = [1.0, -1.0, 0.0, 0.0, D, -D, D, -D];
pub(super) const GRADIENT_Y: [f64; 8] = [0.0, 0.0, 1.0, -1.0, D, D, -D, -D];

/// 2-D gradient noise in about `[-1, 1]`, one lattice cell per unit.
#[inline]
pub fn perlin(seed: u32, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i32, y0 as i32);
    let dot = |cx: i32, cy: i32, dx: f64, dy: f64| {
        let g = (hash(seed, cx, cy) & 7) as usize;
        GRADIENT_X[g] * dx + GRADIENT_Y[g] * dy
    };
    let (u, v) = (fade(fx), fade(fy));
    let n00 = dot(ix, iy, fx, fy);
    let n10 = dot(ix.wrapping_add(1), iy, fx - 1.0, fy);
    let n01 = dot(ix, iy.wrapping_add(1), fx, fy - 1.0);
    let n11 = dot(ix.wrapping_add(1), iy.wrapping_add(1), fx - 1.0, fy - 1.0);
    let a = n00 + u * (n10 - n00);
    let b = n01 + u * (n11 - n01);
    1.4 * (a + v * (b - a))
}

/// Perlin's quintic fade.
#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// The seeds of a batch of noise samples: one for all, or one each.
#[derive(Clone, Copy, Debug)]
pub(super) enum Seeds<'a> {
    One(u32),
    Each(&'a [u32]),
}

impl Seeds<'_> {
    #[inline]
    fn get(&self, i: usize) -> u32 {
        match self {
            Seeds::One(s) => *s,
            Seeds::Each(s) => s[i],
        }
    }
}

/// `out[i] = perlin(seed_i, xs[i] / scale, ys[i] / scale)` for every `i` of `out`
/// (`xs`, `ys` and `Seeds::Each` at least as long). Lattice coordinates beyond
/// ±2³¹ (world coordinates beyond 30 000 km at the finest scale) are outside its range.
pub(super) fn perlin_batch(seeds: Seeds, xs: &[f64], ys: &[f64], scale: f64, out: &mut [f64]) {
    let n = out.len().min(xs.len()).min(ys.len());
    let n = match seeds {
        Seeds::Each(s) => n.min(s.len()),
        Seeds::One(_) => n,
    };
    let done = super::noise_simd::perlin_batch(seeds, &xs[..n], &ys[..n], scale, &mut out[..n]);
    perlin_batch_scalar(seeds, xs, ys, scale, &mut out[..n], done);
}

/// The scalar batch from sample `from` on.
pub(super) fn perlin_batch_scalar(
    seeds: Seeds,
    xs: &[f64],
    ys: &[f64],
    scale: f64,
    out: &mut [f64],
    from: usize,
) {
    for i in from..out.len() {
        out[i] = perlin(seeds.get(i), xs[i] / scale, ys[i] / scale);
    }
}

/// Cellular noise: distances to the nearest and second-nearest feature points and the
/// hash of the nearest cell.
pub(super) fn worley(seed: u32, x: f64, y: f64) -> (f64, f64, u32) {
    let (ix, iy) = (x.floor() as i32, y.floor() as i32);
    let (mut f1, mut f2, mut id) = (f64::MAX, f64::MAX, 0);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (cx, cy) = (ix.wrapping_add(dx), iy.wrapping_add(dy));
            let h = hash(seed, cx, cy);
            let px = cx as f64 + unit(h);
            let py = cy as f64 + unit(hash(h, 5, 9));
            let (ex, ey) = (px - x, py - y);
            let d = (ex * ex + ey * ey).sqrt();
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

/// [`worley`] of `(xs[i] / scale, ys[i] / scale)` for every `i` of the outputs.
pub(super) fn worley_batch(
    seed: u32,
    xs: &[f64],
    ys: &[f64],
    scale: f64,
    f1: &mut [f64],
    f2: &mut [f64],
    id: &mut [u32],
) {
    let n = f1
        .len()
        .min(f2.len())
        .min(id.len())
        .min(xs.len())
        .min(ys.len());
    let done = super::noise_simd::worley_batch(
        seed,
        &xs[..n],
        &ys[..n],
        scale,
        &mut f1[..n],
        &mut f2[..n],
        &mut id[..n],
    );
    for i in done..n {
        (f1[i], f2[i], id[i]) = worley(seed, xs[i] / scale, ys[i] / scale);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Coordinates as the ceiling samples them: world positions over kilometres, at
    /// every scale the ceiling uses, exact lattice points and negative ones among them;
    /// the second half in rows of a centimetre's steps, as a frame's pixels meet the
    /// back (groups of samples in one cell, and groups across cells).
    fn samples(n: usize) -> (Vec<f64>, Vec<f64>, Vec<u32>) {
        let mut rng = Rng::new(11);
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        let mut seeds = Vec::new();
        let (mut row_x, mut row_y) = (0.0, 0.0);
        for i in 0..n {
            if i >= n / 2 {
                if i % 97 == 0 {
                    (row_x, row_y) = ((rng.uniform() - 0.5) * 80.0, (rng.uniform() - 0.5) * 8.0);
                }
                row_x += 0.01;
                row_y += 0.002;
                xs.push(row_x);
                ys.push(row_y);
                seeds.push(7);
                continue;
            }
            let spread = [1.0, 40.0, 3000.0][i % 3];
            let (x, y) = (
                (rng.uniform() - 0.3) * spread,
                (rng.uniform() - 0.5) * spread,
            );
            // Every seventh sample on a lattice line.
            let x = if i % 7 == 0 { x.round() } else { x };
            xs.push(x);
            ys.push(y);
            seeds.push((rng.uniform() * 4e9) as u32);
        }
        (xs, ys, seeds)
    }

    #[test]
    fn the_batches_give_the_samples_bits() {
        let (xs, ys, seeds) = samples(1003);
        for scale in [0.016, 0.1, 0.45, 2.5] {
            let mut out = vec![0.0; xs.len()];
            perlin_batch(Seeds::One(0x9e37), &xs, &ys, scale, &mut out);
            for i in 0..xs.len() {
                let one = perlin(0x9e37, xs[i] / scale, ys[i] / scale);
                assert_eq!(out[i].to_bits(), one.to_bits(), "{i} at {scale}");
            }
            perlin_batch(Seeds::Each(&seeds), &xs, &ys, scale, &mut out);
            for i in 0..xs.len() {
                let one = perlin(seeds[i], xs[i] / scale, ys[i] / scale);
                assert_eq!(out[i].to_bits(), one.to_bits(), "{i} at {scale}");
            }
            let (mut f1, mut f2, mut id) = (vec![0.0; 1003], vec![0.0; 1003], vec![0; 1003]);
            worley_batch(0x1234, &xs, &ys, scale, &mut f1, &mut f2, &mut id);
            for i in 0..xs.len() {
                let (a, b, h) = worley(0x1234, xs[i] / scale, ys[i] / scale);
                assert_eq!(
                    (f1[i].to_bits(), f2[i].to_bits(), id[i]),
                    (a.to_bits(), b.to_bits(), h),
                    "{i} at {scale}"
                );
            }
        }
    }

    #[test]
    fn the_vector_kernels_give_the_scalar_bits() {
        // Called directly, whatever TIMTAM_SCALAR says.
        let (xs, ys, seeds) = samples(517);
        let mut vector = vec![0.0; xs.len()];
        let done = super::super::noise_simd::perlin_batch_detected(
            Seeds::Each(&seeds),
            &xs,
            &ys,
            0.35,
            &mut vector,
        );
        let mut scalar = vec![0.0; xs.len()];
        perlin_batch_scalar(Seeds::Each(&seeds), &xs, &ys, 0.35, &mut scalar, 0);
        for i in 0..done {
            assert_eq!(vector[i].to_bits(), scalar[i].to_bits(), "{i}");
        }
        if crate::cpu::Features::detected().avx2 {
            assert_eq!(done, xs.len() / 4 * 4);
        }
    }

    #[test]
    fn noise_is_bounded_and_smooth() {
        let mut rng = Rng::new(3);
        for _ in 0..10_000 {
            let (x, y) = (rng.uniform() * 100.0 - 50.0, rng.uniform() * 100.0 - 50.0);
            let n = perlin(5, x, y);
            assert!(n.abs() <= 1.4, "{n}");
            assert!((perlin(5, x + 1e-6, y) - n).abs() < 1e-4);
            let (f1, f2, _) = worley(5, x, y);
            assert!(f1 <= f2 && f2 < 2.0);
        }
    }
}
