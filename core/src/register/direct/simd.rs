//! The alignment's vector kernel (x86-64 AVX2): the image level's bilinear samples at
//! eight template pixels at a time, with the safe entry point that chooses it at run
//! time ([`crate::cpu::features`]; `TIMTAM_SCALAR=1` forces the scalar code). It does
//! the operations of [`super::Placement::sample`] in the same order, without fused
//! multiply-adds, so the samples have the scalar code's bits; the tests below compare
//! them.
#![allow(unsafe_code)]

use super::Placement;
use super::grids::Level;

/// `samples[k] = place.sample(level, xs[k], ys[k])` for every `k` of `samples`
/// (`xs`, `ys` and `seen` at least as long): the value where `seen[k]`, and
/// `seen[k] = false` where the sample is off the level's seen pixels.
pub(super) fn sample_many(
    place: &Placement,
    level: &Level,
    xs: &[f32],
    ys: &[f32],
    samples: &mut [f32],
    seen: &mut [bool],
) {
    let n = samples.len().min(seen.len()).min(xs.len()).min(ys.len());
    let done = if crate::cpu::features().avx2 {
        sample_many_detected(
            place,
            level,
            &xs[..n],
            &ys[..n],
            &mut samples[..n],
            &mut seen[..n],
        )
    } else {
        0
    };
    sample_many_scalar(
        place,
        level,
        xs,
        ys,
        &mut samples[..n],
        &mut seen[..n],
        done,
    );
}

/// The scalar samples from `from` on.
fn sample_many_scalar(
    place: &Placement,
    level: &Level,
    xs: &[f32],
    ys: &[f32],
    samples: &mut [f32],
    seen: &mut [bool],
    from: usize,
) {
    for k in from..samples.len() {
        match place.sample(level, xs[k], ys[k]) {
            Some(s) => (samples[k], seen[k]) = (s, true),
            None => (samples[k], seen[k]) = (0.0, false),
        }
    }
}

/// The vector part on whatever the processor has, whatever `TIMTAM_SCALAR` says: how
/// many samples it drew (a multiple of eight).
fn sample_many_detected(
    place: &Placement,
    level: &Level,
    xs: &[f32],
    ys: &[f32],
    samples: &mut [f32],
    seen: &mut [bool],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::Features::detected().avx2 {
        // SAFETY: the processor has AVX2 (detected just above).
        return unsafe { x86::sample_many_avx2(place, level, xs, ys, samples, seen) };
    }
    let _ = (place, level, xs, ys, samples, seen);
    0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::super::Placement;
    use super::super::grids::Level;
    use std::arch::x86_64::*;

    /// # Safety
    /// The processor must have AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn sample_many_avx2(
        place: &Placement,
        level: &Level,
        xs: &[f32],
        ys: &[f32],
        samples: &mut [f32],
        seen: &mut [bool],
    ) -> usize {
        let n = samples.len().min(seen.len()).min(xs.len()).min(ys.len()) / 8 * 8;
        let (w, h) = (level.width, level.height);
        // The gathers read `value[i..=i + w + 1]`, `i <= (h - 2) w + w - 2`: within it
        // where these hold.
        if w < 2 || h < 2 || w >= i32::MAX as usize / h.max(1) || level.value.len() < w * h {
            return 0;
        }
        let (a, b, c0) = (
            _mm256_set1_ps(place.a),
            _mm256_set1_ps(place.b),
            _mm256_set1_ps(place.c0),
        );
        let (d, e, q0) = (
            _mm256_set1_ps(place.d),
            _mm256_set1_ps(place.e),
            _mm256_set1_ps(place.q0),
        );
        let zero = _mm256_setzero_ps();
        let (last_c, last_q) = (
            _mm256_set1_epi32(w as i32 - 1),
            _mm256_set1_epi32(h as i32 - 1),
        );
        let width = _mm256_set1_epi32(w as i32);
        let values = level.value.as_ptr().cast::<i64>();
        let mut k = 0;
        while k < n {
            // SAFETY: `k + 8 <= n`, within both slices.
            let (x, y) = unsafe {
                (
                    _mm256_loadu_ps(xs.as_ptr().add(k)),
                    _mm256_loadu_ps(ys.as_ptr().add(k)),
                )
            };
            let fc = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(a, x), _mm256_mul_ps(b, y)), c0);
            let fq = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(d, x), _mm256_mul_ps(e, y)), q0);
            // Also refuses NaN.
            let positive = _mm256_castps_si256(_mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(fc, zero),
                _mm256_cmp_ps::<_CMP_GE_OQ>(fq, zero),
            ));
            // Whole pixels (truncation is the floor of what is not negative; beyond
            // 2^31 the conversion gives i32::MIN, refused below).
            let (ic, iq) = (_mm256_cvttps_epi32(fc), _mm256_cvttps_epi32(fq));
            let inside = _mm256_and_si256(
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(last_c, ic),
                    _mm256_cmpgt_epi32(last_q, iq),
                ),
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(ic, _mm256_set1_epi32(-1)),
                    _mm256_cmpgt_epi32(iq, _mm256_set1_epi32(-1)),
                ),
            );
            let lanes = _mm256_and_si256(positive, inside);
            let i = _mm256_add_epi32(_mm256_mullo_epi32(iq, width), ic);
            let below = _mm256_add_epi32(i, width);
            // Each lane's two neighbouring pixels of a row read as one pair, four
            // lanes a gather.
            let (lo, hi) = (
                _mm256_cvtepi32_epi64(_mm256_castsi256_si128(lanes)),
                _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(lanes)),
            );
            let pairs = |at: __m256i| {
                // SAFETY: only the lanes in `lanes` are read, each pair within `value`
                // (checked above).
                let (p_lo, p_hi) = unsafe {
                    (
                        _mm256_mask_i32gather_epi64::<4>(
                            _mm256_setzero_si256(),
                            values,
                            _mm256_castsi256_si128(at),
                            lo,
                        ),
                        _mm256_mask_i32gather_epi64::<4>(
                            _mm256_setzero_si256(),
                            values,
                            _mm256_extracti128_si256::<1>(at),
                            hi,
                        ),
                    )
                };
                let (p_lo, p_hi) = (_mm256_castsi256_ps(p_lo), _mm256_castsi256_ps(p_hi));
                // `[l0 r0 l1 r1 | l2 r2 l3 r3]`, `[l4 r4 .. | ..]` into the lefts and the
                // rights in lane order.
                let left = _mm256_castps_pd(_mm256_shuffle_ps::<0b10_00_10_00>(p_lo, p_hi));
                let right = _mm256_castps_pd(_mm256_shuffle_ps::<0b11_01_11_01>(p_lo, p_hi));
                (
                    _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(left)),
                    _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(right)),
                )
            };
            let (v00, v10) = pairs(i);
            let (v01, v11) = pairs(below);
            let ac = _mm256_sub_ps(fc, _mm256_cvtepi32_ps(ic));
            let aq = _mm256_sub_ps(fq, _mm256_cvtepi32_ps(iq));
            let top = _mm256_add_ps(v00, _mm256_mul_ps(ac, _mm256_sub_ps(v10, v00)));
            let bottom = _mm256_add_ps(v01, _mm256_mul_ps(ac, _mm256_sub_ps(v11, v01)));
            let s = _mm256_add_ps(top, _mm256_mul_ps(aq, _mm256_sub_ps(bottom, top)));
            // Seen where inside and none of the four pixels is NaN.
            let mask = _mm256_and_ps(
                _mm256_castsi256_ps(lanes),
                _mm256_cmp_ps::<_CMP_ORD_Q>(s, s),
            );
            let s = _mm256_and_ps(s, mask);
            // SAFETY: `k + 8 <= n`, within `samples`.
            unsafe { _mm256_storeu_ps(samples.as_mut_ptr().add(k), s) };
            // The lanes' masks (all ones or zeros) narrowed to a byte each, in lane
            // order, and kept as `1` or `0`: the eight flags in one store.
            let m = _mm256_castps_si256(mask);
            let words =
                _mm_packs_epi32(_mm256_castsi256_si128(m), _mm256_extracti128_si256::<1>(m));
            let flags = _mm_and_si128(_mm_packs_epi16(words, words), _mm_set1_epi8(1));
            // SAFETY: `k + 8 <= n`, within `seen`; each byte written is 0 or 1, a
            // `bool`'s own bits.
            unsafe { _mm_storel_epi64(seen.as_mut_ptr().add(k).cast::<__m128i>(), flags) };
            k += 8;
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::super::Warp;
    use super::*;
    use crate::grid::PixelRect;
    use crate::rng::Rng;

    #[test]
    fn the_vector_samples_have_the_scalar_bits() {
        let mut rng = Rng::new(5);
        let (w, h) = (61usize, 37usize);
        let value: Vec<f32> = (0..w * h).map(|_| (rng.uniform() * 255.0) as f32).collect();
        // Holes in what is seen, and the edges.
        let valid: Vec<u8> = (0..w * h).map(|_| (rng.uniform() > 0.1) as u8).collect();
        let rect = PixelRect {
            c0: -20,
            q0: 11,
            width: w as u32,
            height: h as u32,
        };
        let level = Level::new(0.01, rect, value, valid);
        let n = 4003;
        for turn in [0.0, 0.3, -2.0] {
            let warp = Warp::rigid(turn, 0.02, -0.05);
            let place = Placement::new(&warp, &level, [-0.1, -0.3]);
            // From well off the level to well inside it, whole pixels among them.
            let mut xs: Vec<f32> = (0..n).map(|_| (rng.uniform() - 0.5) as f32 * 0.9).collect();
            let ys: Vec<f32> = (0..n).map(|_| (rng.uniform() - 0.5) as f32 * 0.6).collect();
            xs[7] = f32::NAN;
            xs[9] = 1e30;
            let (mut vector, mut vector_seen) = (vec![0f32; n], vec![false; n]);
            let done =
                sample_many_detected(&place, &level, &xs, &ys, &mut vector, &mut vector_seen);
            let (mut scalar, mut scalar_seen) = (vec![0f32; n], vec![false; n]);
            sample_many_scalar(&place, &level, &xs, &ys, &mut scalar, &mut scalar_seen, 0);
            let mut seen = 0;
            for k in 0..done {
                assert_eq!(vector_seen[k], scalar_seen[k], "{k}");
                if scalar_seen[k] {
                    seen += 1;
                    assert_eq!(vector[k].to_bits(), scalar[k].to_bits(), "{k}");
                }
            }
            if crate::cpu::Features::detected().avx2 {
                assert_eq!(done, n / 8 * 8);
                assert!(seen > n / 10 && seen < done, "{seen} of {done} seen");
            }
        }
    }
}
