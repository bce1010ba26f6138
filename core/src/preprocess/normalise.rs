//! Patch normalisation (the first paper's Algorithm 1): `clamp(I0 + gamma * (I - mean),
//! 0, 255)` with the mean over the valid pixels of an `l_patch` square window, by
//! separable window sums in exact integers (a ring of rows keeps them in cache), O(1)
//! per pixel.

use super::I0;

/// Scratch buffers for [`patch_normalise_into`], reused across frames.
#[derive(Default)]
pub struct NormaliseScratch {
    prefix_s: Vec<u32>,
    prefix_c: Vec<u32>,
    hs: Vec<u32>,
    hc: Vec<u32>,
    vs: Vec<u32>,
    vc: Vec<u32>,
}

/// Patch normalisation (Algorithm 1): `clamp(I0 + gamma * (I - mean), 0, 255)` with the
/// mean over the valid pixels of the `l_patch` × `l_patch` window (clipped at the
/// patch border), by separable window sums.
pub fn patch_normalise(
    value: &[f32],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
) -> Vec<u8> {
    let fixed: Vec<u16> = value
        .iter()
        .map(|&v| (v * 256.0).round().clamp(0.0, 65535.0) as u16)
        .collect();
    let mut out = Vec::new();
    patch_normalise_into(
        &fixed,
        valid,
        width,
        height,
        l_patch,
        gamma,
        &mut NormaliseScratch::default(),
        &mut out,
    );
    out
}

/// [`patch_normalise`] on 8.8 fixed-point values (sums in exact integers) into a
/// caller-owned output, with reusable scratch. Compiled for AVX2 and AVX-512 too and
/// chosen at run time (see [`super::simd`]).
#[allow(clippy::too_many_arguments)]
pub fn patch_normalise_into(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    super::simd::normalise(value, valid, width, height, l_patch, gamma, scratch, out)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn normalise_impl(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    let n = width * height;
    out.clear();
    out.resize(n, 0);
    if n == 0 || value.len() < n || valid.len() < n {
        return;
    }
    let r = l_patch / 2;
    // Rows stream through a ring of 2r+1 rows of horizontal window sums, so the
    // working set stays in cache whatever the patch size.
    let ring = (2 * r + 1).min(height);
    let sc = scratch;
    sc.hs.clear();
    sc.hs.resize(ring * width, 0);
    sc.hc.clear();
    sc.hc.resize(ring * width, 0);
    sc.prefix_s.resize(width + 1, 0);
    sc.prefix_c.resize(width + 1, 0);
    sc.vs.clear();
    sc.vs.resize(width, 0);
    sc.vc.clear();
    sc.vc.resize(width, 0);
    let horizontal = |row: usize, sc: &mut NormaliseScratch| {
        let base = row * width;
        let (vals, oks) = (&value[base..base + width], &valid[base..base + width]);
        prefix_row(vals, oks, &mut sc.prefix_s[1..], &mut sc.prefix_c[1..]);
        let slot = (row % ring) * width;
        let (ps, pc) = (&sc.prefix_s, &sc.prefix_c);
        let (hs, hc) = (
            &mut sc.hs[slot..slot + width],
            &mut sc.hc[slot..slot + width],
        );
        // Interior columns have full windows: a vectorisable difference of prefixes.
        let inner = width.saturating_sub(2 * r);
        if width > 2 * r {
            let (hi_s, lo_s) = (&ps[2 * r + 1..2 * r + 1 + inner], &ps[..inner]);
            let (hi_c, lo_c) = (&pc[2 * r + 1..2 * r + 1 + inner], &pc[..inner]);
            for (((o, a), b), ((oc, ac), bc)) in hs[r..r + inner]
                .iter_mut()
                .zip(hi_s)
                .zip(lo_s)
                .zip(hc[r..r + inner].iter_mut().zip(hi_c).zip(lo_c))
            {
                *o = a - b;
                *oc = ac - bc;
            }
        }
        for col in (0..r.min(width)).chain((r + inner).max(r.min(width))..width) {
            let lo = col.saturating_sub(r);
            let hi = (col + r + 1).min(width);
            hs[col] = ps[hi] - ps[lo];
            hc[col] = pc[hi] - pc[lo];
        }
    };
    for row in 0..r.min(height) {
        horizontal(row, sc);
        let slot = (row % ring) * width;
        add_rows(
            &mut sc.vs,
            &mut sc.vc,
            &sc.hs[slot..slot + width],
            &sc.hc[slot..slot + width],
        );
    }
    for row in 0..height {
        if row > r {
            // Leaves the window; its slot is about to be reused by row + r.
            let slot = ((row - r - 1) % ring) * width;
            let (hs, hc) = (&sc.hs[slot..slot + width], &sc.hc[slot..slot + width]);
            for ((s, c), (a, b)) in sc
                .vs
                .iter_mut()
                .zip(sc.vc.iter_mut())
                .zip(hs.iter().zip(hc))
            {
                *s -= a;
                *c -= b;
            }
        }
        let add = row + r;
        if add < height {
            horizontal(add, sc);
            let slot = (add % ring) * width;
            add_rows(
                &mut sc.vs,
                &mut sc.vc,
                &sc.hs[slot..slot + width],
                &sc.hc[slot..slot + width],
            );
        }
        let base = row * width;
        let (vals, oks, dst) = (
            &value[base..base + width],
            &valid[base..base + width],
            &mut out[base..base + width],
        );
        output_row(vals, oks, &sc.vs, &sc.vc, gamma, dst);
    }
}

/// Running sums along a row: `ps[i]` of the valid values up to pixel `i`, `pc[i]` of
/// the validity flags. Sixteen pixels at a time with an in-register scan where the
/// processor has AVX-512 (the same integers).
#[inline(always)]
pub(super) fn prefix_row(vals: &[u16], oks: &[u8], ps: &mut [u32], pc: &mut [u32]) {
    let (done, mut s, mut c) = super::simd::prefix_row_head(vals, oks, ps, pc);
    let rest = ps[done..].iter_mut().zip(pc[done..].iter_mut());
    for ((ps, pc), (&x, &ok)) in rest.zip(vals[done..].iter().zip(&oks[done..])) {
        s += if ok != 0 { x as u32 } else { 0 };
        c += ok as u32;
        *ps = s;
        *pc = c;
    }
}

/// The normalised values of one row from its window sums: `clamp(I0 + gamma * (x -
/// mean), 0, 255)` rounded half up, 0 where invalid.
#[inline(always)]
pub(super) fn output_row(
    vals: &[u16],
    oks: &[u8],
    vs: &[u32],
    vc: &[u32],
    gamma: f32,
    dst: &mut [u8],
) {
    let done = super::simd::output_row_head(vals, oks, vs, vc, gamma, dst);
    for ((d, (&x, &ok)), (&s, &c)) in dst[done..]
        .iter_mut()
        .zip(vals[done..].iter().zip(&oks[done..]))
        .zip(vs[done..].iter().zip(&vc[done..]))
    {
        let mean = s as f32 / (c.max(1) as f32);
        // Round half up by truncation after clamping (cheaper than `round`).
        let y = ((I0 + gamma * (x as f32 - mean) * (1.0 / 256.0)).clamp(0.0, 255.0) + 0.5) as u8;
        *d = if ok != 0 { y } else { 0 };
    }
}

#[inline]
fn add_rows(vs: &mut [u32], vc: &mut [u32], hs: &[u32], hc: &[u32]) {
    for ((s, c), (a, b)) in vs.iter_mut().zip(vc.iter_mut()).zip(hs.iter().zip(hc)) {
        *s += a;
        *c += b;
    }
}
