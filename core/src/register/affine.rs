//! What the rigid registration cannot see: the affine misfit of two registered frames on
//! the ceiling grid ([`super::direct::affine_misfit`] fits it). Where the back is not the
//! plane the mosaic assumes, the apparent motion of a point is the camera's motion
//! scaled by `1 - h/Z` of its depth `Z`, so a ceiling that slopes across the overlap
//! turns the apparent motion (a rotation bias) and one that slopes along it stretches it.
//! From the misfit's linear part this module reads the rotation the relief cannot bias
//! and, along the motion, how much the depth changes ([`super::relief`]).

/// The misfit `d(x) = shift + linear · (x - centre)` (world metres) that takes a point
/// of the registered frame `b` to where frame `a` shows the same ceiling: `b(x) = a(x +
/// d(x))`, with the standard deviations of its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AffineMisfit {
    /// World position the misfit is centred on (the overlap's centroid), metres.
    pub centre: [f64; 2],
    pub shift: [f64; 2],
    /// Row-major: `[[dxx, dxy], [dyx, dyy]]`.
    pub linear: [[f64; 2]; 2],
    /// Standard deviations of `shift` (metres) and of the linear part's entries.
    pub sigma_shift: f64,
    pub sigma_linear: f64,
    /// Pixels the fit used.
    pub pixels: usize,
}

impl AffineMisfit {
    /// The rotation frame `b` needs (radians, anticlockwise), read where a depth
    /// gradient cannot fake one: with `t_world` the motion of `b`'s camera centre from
    /// `a`'s, the relief displaces every point along `t_world` only (by `-t (g·(x -
    /// centre)) / h` for a depth gradient `g`), so the rotation is how the misfit across
    /// the motion varies along it. `None` where the motion is too short to give a
    /// direction.
    pub fn rotation(&self, t_world: [f64; 2]) -> Option<f64> {
        let u = direction(t_world)?;
        Some(self.linear_form([-u[1], u[0]], u))
    }

    /// The misfit's stretch along the motion `t_world` (dimensionless): `-(depth
    /// change) / h` between the two frames' footprints. `None` where the motion is too
    /// short to give a direction.
    pub fn stretch(&self, t_world: [f64; 2]) -> Option<f64> {
        let u = direction(t_world)?;
        Some(self.linear_form(u, u))
    }

    /// `aᵀ · linear · b`: how the misfit's component along `a` varies along `b`.
    fn linear_form(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let l = &self.linear;
        a[0] * (l[0][0] * b[0] + l[0][1] * b[1]) + a[1] * (l[1][0] * b[0] + l[1][1] * b[1])
    }
}

/// The unit vector along `t_world`, `None` for a motion under 5 cm.
fn direction(t_world: [f64; 2]) -> Option<[f64; 2]> {
    let len = t_world[0].hypot(t_world[1]);
    (len >= 0.05).then(|| [t_world[0] / len, t_world[1] / len])
}

/// `value` smoothed by the binomial kernel `[1 4 6 4 1] / 16` along rows and columns,
/// [`SMOOTHING_PASSES`] times (a Gaussian of two pixels' sigma), each pixel from its
/// seen neighbours only; unseen pixels are 0. Both frames of a misfit are smoothed
/// alike before it is fitted: sampled between pixel centres, bilinear interpolation
/// averages the sensor's noise, so the raw images' misfit is lowest where the samples
/// fall between pixels, a turn of a fraction of a milliradian away from the truth, to
/// either side. The smoothing leaves the interpolation little noise to average.
pub fn smoothed(value: &[u8], valid: &[u8], width: usize, height: usize) -> Vec<f32> {
    let n = width * height;
    if value.len() < n || valid.len() < n {
        return vec![0.0; value.len()];
    }
    let value: Vec<f32> = value[..n].iter().map(|&v| v as f32).collect();
    smoothed_by(&value, valid, width, height, SMOOTHING_PASSES)
}

/// `value` smoothed as by [`smoothed`], with `passes` passes of the kernel.
pub fn smoothed_by(
    value: &[f32],
    valid: &[u8],
    width: usize,
    height: usize,
    passes: usize,
) -> Vec<f32> {
    crate::cpu::compiled_for_vectors(
        #[inline(always)]
        || smoothed_by_impl(value, valid, width, height, passes),
    )
}

/// [`smoothed_by`], inlined into the vector build.
#[inline(always)]
fn smoothed_by_impl(
    value: &[f32],
    valid: &[u8],
    width: usize,
    height: usize,
    passes: usize,
) -> Vec<f32> {
    let n = width * height;
    if value.len() < n || valid.len() < n {
        return vec![0.0; value.len()];
    }
    if n == 0 {
        return Vec::new();
    }
    // The kernel over value × seen and over seen, then their ratio: each pass is the
    // same 5-tap sum, along rows and then along columns.
    let mut weighted: Vec<f32> = value[..n]
        .iter()
        .zip(&valid[..n])
        .map(|(&v, &m)| if m != 0 { v } else { 0.0 })
        .collect();
    let mut scratch = vec![0f32; n];
    for _ in 0..passes {
        smooth_pass(&mut weighted, &mut scratch, width, height);
    }
    let seen = if passes == 1 && valid[..n].iter().all(|&m| m != 0) {
        // Every pixel seen: one pass over the seen layer is its row's kernel sum times
        // its column's, each a sum of sixteenths, so the product is the two passes'
        // sum exactly.
        let (mut along, mut down) = (vec![0f32; width], vec![0f32; height]);
        binomial_row(&vec![1.0; width], &mut along);
        binomial_row(&vec![1.0; height], &mut down);
        let mut seen = vec![0f32; n];
        for (row, &d) in seen.chunks_exact_mut(width).zip(&down) {
            for (s, &a) in row.iter_mut().zip(&along) {
                *s = d * a;
            }
        }
        seen
    } else {
        let mut seen: Vec<f32> = valid[..n].iter().map(|&m| (m != 0) as u8 as f32).collect();
        for _ in 0..passes {
            smooth_pass(&mut seen, &mut scratch, width, height);
        }
        seen
    };
    weighted
        .iter()
        .zip(&seen)
        .zip(&valid[..n])
        .map(|((&s, &w), &m)| if m != 0 && w > 0.0 { s / w } else { 0.0 })
        .collect()
}

/// One pass of the [`BINOMIAL`] kernel over `layer` (`width` × `height`), along the
/// rows into `scratch` and then down the columns back into `layer`; samples off the
/// layer count 0.
#[inline(always)]
fn smooth_pass(layer: &mut [f32], scratch: &mut [f32], width: usize, height: usize) {
    for (row, out) in layer
        .chunks_exact(width)
        .zip(scratch.chunks_exact_mut(width))
    {
        binomial_row(row, out);
    }
    // Down the columns, a row at a time: each output row the kernel's sum of the five
    // input rows around it, in the kernel's order (the rows off the layer left out).
    let [k0, k1, k2, k3, k4] = BINOMIAL;
    for y in 0..height {
        let out = &mut layer[y * width..(y + 1) * width];
        if y >= 2 && y + 2 < height {
            let row = |j: usize| &scratch[(y + j - 2) * width..(y + j - 1) * width];
            let (a, b, c, d, e) = (row(0), row(1), row(2), row(3), row(4));
            for (o, ((((a, b), c), d), e)) in
                out.iter_mut().zip(a.iter().zip(b).zip(c).zip(d).zip(e))
            {
                *o = k0 * a + k1 * b + k2 * c + k3 * d + k4 * e;
            }
            continue;
        }
        out.fill(0.0);
        for (j, k) in BINOMIAL.iter().enumerate() {
            let source = y as i64 + j as i64 - 2;
            if source < 0 || source >= height as i64 {
                continue;
            }
            let start = source as usize * width;
            for (o, v) in out.iter_mut().zip(&scratch[start..start + width]) {
                *o += k * v;
            }
        }
    }
}

/// How many times [`smoothed`] applies the [`BINOMIAL`] kernel: a Gaussian of two
/// pixels' sigma. On the photograph surveys one pass does as well; on the procedural
/// ceiling, whose detail is coarser, the poses kept improving to about two pixels (its
/// 40 m seed 1 survey 6.8, 5.7, 5.4 and 5.2 mm RMS with 1, 2, 3 and 4 passes, and 4.9
/// with 8, at twice the cost).
pub const SMOOTHING_PASSES: usize = 4;

/// The binomial kernel `[1 4 6 4 1] / 16`.
const BINOMIAL: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// `out[i] = Σ k_j row[i + j - 2]` with the [`BINOMIAL`] kernel, samples off the row
/// counting 0.
#[inline(always)]
fn binomial_row(row: &[f32], out: &mut [f32]) {
    let len = row.len().min(out.len());
    let edge = |i: usize| -> f32 {
        BINOMIAL
            .iter()
            .enumerate()
            .filter_map(|(j, k)| Some(k * row.get((i + j).checked_sub(2)?)?))
            .sum()
    };
    if len < 5 {
        for (i, o) in out.iter_mut().enumerate().take(len) {
            *o = edge(i);
        }
        return;
    }
    // The interior as five shifted slices, which the compiler vectorises.
    let [k0, k1, k2, k3, k4] = BINOMIAL;
    for (o, ((((a, b), c), d), e)) in out[2..len - 2].iter_mut().zip(
        row.iter()
            .zip(&row[1..])
            .zip(&row[2..])
            .zip(&row[3..])
            .zip(&row[4..]),
    ) {
        *o = k0 * a + k1 * b + k2 * c + k3 * d + k4 * e;
    }
    for i in [0, 1, len - 2, len - 1] {
        out[i] = edge(i);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_all_seen_frame_is_smoothed_as_its_two_layers_are_bit_for_bit() {
        // The shortcut for a frame seen everywhere (its weights from the row and column
        // sums) against both layers smoothed and divided.
        let mut rng = crate::rng::Rng::new(9);
        for (w, h) in [(1, 1), (3, 7), (5, 5), (37, 23)] {
            let value: Vec<f32> = (0..w * h)
                .map(|_| (rng.uniform() * 255.0).floor() as f32)
                .collect();
            let valid = vec![1u8; w * h];
            let fast = smoothed_by(&value, &valid, w, h, 1);
            let (mut weighted, mut seen) = (value.clone(), vec![1f32; w * h]);
            let mut scratch = vec![0f32; w * h];
            smooth_pass(&mut weighted, &mut scratch, w, h);
            smooth_pass(&mut seen, &mut scratch, w, h);
            for (k, (f, (s, n))) in fast.iter().zip(weighted.iter().zip(&seen)).enumerate() {
                assert_eq!(f.to_bits(), (s / n).to_bits(), "{w} x {h}, pixel {k}");
            }
        }
        assert!(smoothed_by(&[], &[], 0, 4, 1).is_empty());
    }

    #[test]
    fn the_smoothing_is_a_binomial_over_the_seen_pixels_only() {
        let (w, h) = (21usize, 19usize);
        // A spike in a flat field spreads as the kernel's passes compounded: [1 4 6 4 1]
        // applied n times is the binomial of order 4n, C(4n, k) / 2^(4n).
        let mut value = vec![100u8; w * h];
        value[9 * w + 10] = 116;
        let valid = vec![1u8; w * h];
        let out = smoothed(&value, &valid, w, h);
        let order = 4 * SMOOTHING_PASSES as i64;
        let binomial = |k: i64| -> f64 {
            if k < 0 || k > order {
                return 0.0;
            }
            (0..k).fold(1.0, |c, i| c * (order - i) as f64 / (i + 1) as f64)
                / 2f64.powi(order as i32)
        };
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as i64 - 10, y as i64 - 9);
                let expected = 100.0 + 16.0 * binomial(dx + order / 2) * binomial(dy + order / 2);
                assert!(
                    (out[y * w + x] as f64 - expected).abs() < 1e-3,
                    "({x}, {y}): {} against {expected}",
                    out[y * w + x]
                );
            }
        }
        // Unseen pixels neither count nor get a value: a seen field of 50 beside an
        // unseen one of 250 stays 50.
        let value: Vec<u8> = (0..w * h)
            .map(|i| if i % w < 4 { 50 } else { 250 })
            .collect();
        let valid: Vec<u8> = (0..w * h).map(|i| (i % w < 4) as u8).collect();
        let out = smoothed(&value, &valid, w, h);
        for (i, v) in out.iter().enumerate() {
            let expected = if i % w < 4 { 50.0 } else { 0.0 };
            assert!((v - expected).abs() < 1e-4, "pixel {i}: {v}");
        }
    }

    fn linear_only(linear: [[f64; 2]; 2]) -> AffineMisfit {
        AffineMisfit {
            centre: [0.0, 0.0],
            shift: [0.0, 0.0],
            linear,
            sigma_shift: 0.0,
            sigma_linear: 0.0,
            pixels: 0,
        }
    }

    #[test]
    fn a_depth_gradient_does_not_rotate() {
        // Motion t along world x, a ceiling 2.5 m away rising 1 cm a metre along x and
        // 2 cm a metre across: d = -t (g·x) / h plus a true rotation of 1 mrad.
        let (t, h, g, rot) = (0.5, 2.5, [0.01, 0.02], 0.001);
        let misfit = linear_only([[-t * g[0] / h, -t * g[1] / h - rot], [rot, 0.0]]);
        assert!((misfit.rotation([t, 0.0]).unwrap() - rot).abs() < 1e-12);
        // The antisymmetric part, which a rigid fit reads, is biased by t g_y / (2 h).
        let antisymmetric = (misfit.linear[1][0] - misfit.linear[0][1]) / 2.0;
        assert!((antisymmetric - rot - t * g[1] / (2.0 * h)).abs() < 1e-12);
        // The same seen driving along y.
        let misfit = linear_only([[0.0, -rot], [rot - t * g[0] / h, -t * g[1] / h]]);
        assert!((misfit.rotation([0.0, t]).unwrap() - rot).abs() < 1e-12);
        assert!(misfit.rotation([0.01, 0.0]).is_none());
    }

    #[test]
    fn the_stretch_along_the_motion_is_the_depth_change() {
        // As above: over the motion t the ceiling gets deeper by t g_x driving along x,
        // by t g_y driving along y, and the stretch is minus that over h.
        let (t, h, g, rot) = (0.5, 2.5, [0.01, 0.02], 0.001);
        let along_x = linear_only([[-t * g[0] / h, -t * g[1] / h - rot], [rot, 0.0]]);
        let step = -h * along_x.stretch([t, 0.0]).unwrap();
        assert!((step - t * g[0]).abs() < 1e-12, "{step}");
        let along_y = linear_only([[0.0, -rot], [rot - t * g[0] / h, -t * g[1] / h]]);
        let step = -h * along_y.stretch([0.0, t]).unwrap();
        assert!((step - t * g[1]).abs() < 1e-12, "{step}");
        // Driving back along -y, the ceiling gets shallower by t g_y.
        let back = linear_only([[0.0, -rot], [rot + t * g[0] / h, t * g[1] / h]]);
        let step = -h * back.stretch([0.0, -t]).unwrap();
        assert!((step + t * g[1]).abs() < 1e-12, "{step}");
        assert!(along_x.stretch([0.0, 0.01]).is_none());
    }
}
