//! The patch normalisation's vector kernels: a row's running sums and a normalised
//! row's bytes, and the whole normalisation compiled for AVX2 or AVX-512, each behind
//! an entry point that picks the widest instruction set the processor has.
#![allow(unsafe_code)]

use crate::preprocess::NormaliseScratch;

/// Patch normalisation compiled for the widest instruction set the processor has.
#[allow(clippy::too_many_arguments)]
pub(in crate::preprocess) fn normalise(
    value: &[u16],
    valid: &[u8],
    width: usize,
    height: usize,
    l_patch: usize,
    gamma: f32,
    scratch: &mut NormaliseScratch,
    out: &mut Vec<u8>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        let f = crate::cpu::features();
        if f.avx512f {
            // SAFETY: the processor has AVX-512F (detected by `cpu::features`).
            return unsafe {
                x86::normalise_avx512(value, valid, width, height, l_patch, gamma, scratch, out)
            };
        }
        if f.avx2_fma() {
            // SAFETY: the processor has AVX2 and FMA (detected by `cpu::features`).
            return unsafe {
                x86::normalise_avx2(value, valid, width, height, l_patch, gamma, scratch, out)
            };
        }
    }
    crate::preprocess::normalise::normalise_impl(
        value, valid, width, height, l_patch, gamma, scratch, out,
    )
}

/// The leading pixels of a row's running sums, sixteen at a time where the processor
/// has AVX-512: how many it did and the two totals there (`(0, 0, 0)` otherwise).
#[inline(always)]
pub(in crate::preprocess) fn prefix_row_head(
    vals: &[u16],
    oks: &[u8],
    ps: &mut [u32],
    pc: &mut [u32],
) -> (usize, u32, u32) {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx512f {
        // SAFETY: the processor has AVX-512F (detected by `cpu::features`).
        return unsafe { x86::prefix_row_avx512(vals, oks, ps, pc) };
    }
    let _ = (vals, oks, ps, pc);
    (0, 0, 0)
}

/// The leading pixels of a normalised row, eight at a time where the processor has
/// AVX2; returns how many it did.
#[inline(always)]
pub(in crate::preprocess) fn output_row_head(
    vals: &[u16],
    oks: &[u8],
    vs: &[u32],
    vc: &[u32],
    gamma: f32,
    dst: &mut [u8],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2 {
        // SAFETY: the processor has AVX2 (detected by `cpu::features`).
        return unsafe { x86::output_row_avx2(vals, oks, vs, vc, gamma, dst) };
    }
    let _ = (vals, oks, vs, vc, gamma, dst);
    0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// [`crate::preprocess::normalise::output_row`] eight pixels at a time, with the same operations in the same
    /// order (so the same bytes); returns how many leading pixels it did.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn output_row_avx2(
        vals: &[u16],
        oks: &[u8],
        vs: &[u32],
        vc: &[u32],
        gamma: f32,
        dst: &mut [u8],
    ) -> usize {
        let len = vals
            .len()
            .min(oks.len())
            .min(vs.len())
            .min(vc.len())
            .min(dst.len());
        let n = len / 8 * 8;
        let (i0, g, scale) = (
            _mm256_set1_ps(crate::preprocess::I0),
            _mm256_set1_ps(gamma),
            _mm256_set1_ps(1.0 / 256.0),
        );
        let (lo, hi, half) = (
            _mm256_setzero_ps(),
            _mm256_set1_ps(255.0),
            _mm256_set1_ps(0.5),
        );
        let one = _mm256_set1_epi32(1);
        let mut i = 0;
        while i < n {
            // SAFETY: i + 8 <= n <= every slice's length.
            let (x, ok, s, c) = unsafe {
                (
                    _mm_loadu_si128(vals.as_ptr().add(i) as *const __m128i),
                    _mm_loadl_epi64(oks.as_ptr().add(i) as *const __m128i),
                    _mm256_loadu_si256(vs.as_ptr().add(i) as *const __m256i),
                    _mm256_loadu_si256(vc.as_ptr().add(i) as *const __m256i),
                )
            };
            // Window sums stay below 2^31, so the signed conversions are exact as
            // the scalar `u32 as f32`.
            let mean = _mm256_div_ps(
                _mm256_cvtepi32_ps(s),
                _mm256_cvtepi32_ps(_mm256_max_epi32(c, one)),
            );
            let xf = _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(x));
            let y = _mm256_add_ps(
                i0,
                _mm256_mul_ps(_mm256_mul_ps(g, _mm256_sub_ps(xf, mean)), scale),
            );
            let y = _mm256_add_ps(_mm256_min_ps(_mm256_max_ps(y, lo), hi), half);
            let y = _mm256_cvttps_epi32(y);
            let packed16 = _mm256_packus_epi32(y, y);
            let packed16 = _mm256_permute4x64_epi64::<0b11_01_10_00>(packed16);
            let packed8 = _mm_packus_epi16(
                _mm256_castsi256_si128(packed16),
                _mm256_castsi256_si128(packed16),
            );
            let valid =
                _mm_cmpeq_epi8(_mm_cmpeq_epi8(ok, _mm_setzero_si128()), _mm_setzero_si128());
            let out = _mm_and_si128(packed8, valid);
            // SAFETY: as for the loads.
            unsafe { _mm_storel_epi64(dst.as_mut_ptr().add(i) as *mut __m128i, out) };
            i += 8;
        }
        n
    }

    /// [`crate::preprocess::normalise::prefix_row`] sixteen pixels at a time: a scan in four shifted adds,
    /// plus the running total of the pixels before. Returns how many leading pixels it
    /// did and the two totals there.
    ///
    /// # Safety
    /// The processor must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn prefix_row_avx512(
        vals: &[u16],
        oks: &[u8],
        ps: &mut [u32],
        pc: &mut [u32],
    ) -> (usize, u32, u32) {
        let n = vals.len().min(oks.len()).min(ps.len()).min(pc.len()) / 16 * 16;
        let zero = _mm512_setzero_si512();
        let last = _mm512_set1_epi32(15);
        let scan = |x: __m512i| {
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<15>(x, zero));
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<14>(x, zero));
            let x = _mm512_add_epi32(x, _mm512_alignr_epi32::<12>(x, zero));
            _mm512_add_epi32(x, _mm512_alignr_epi32::<8>(x, zero))
        };
        let (mut carry_s, mut carry_c) = (zero, zero);
        let mut i = 0;
        while i < n {
            // SAFETY: i + 16 <= n <= every slice's length.
            let (x, ok) = unsafe {
                (
                    _mm512_cvtepu16_epi32(_mm256_loadu_si256(
                        vals.as_ptr().add(i) as *const __m256i
                    )),
                    _mm512_cvtepu8_epi32(_mm_loadu_si128(oks.as_ptr().add(i) as *const __m128i)),
                )
            };
            let x = _mm512_maskz_mov_epi32(_mm512_test_epi32_mask(ok, ok), x);
            let s = _mm512_add_epi32(scan(x), carry_s);
            let c = _mm512_add_epi32(scan(ok), carry_c);
            // SAFETY: as for the loads.
            unsafe {
                _mm512_storeu_si512(ps.as_mut_ptr().add(i) as *mut __m512i, s);
                _mm512_storeu_si512(pc.as_mut_ptr().add(i) as *mut __m512i, c);
            }
            carry_s = _mm512_permutexvar_epi32(last, s);
            carry_c = _mm512_permutexvar_epi32(last, c);
            i += 16;
        }
        let lane = |v: __m512i| _mm_cvtsi128_si32(_mm512_castsi512_si128(v)) as u32;
        (n, lane(carry_s), lane(carry_c))
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    /// # Safety
    /// The processor must support AVX-512F.
    pub unsafe fn normalise_avx512(
        value: &[u16],
        valid: &[u8],
        width: usize,
        height: usize,
        l_patch: usize,
        gamma: f32,
        scratch: &mut crate::preprocess::NormaliseScratch,
        out: &mut Vec<u8>,
    ) {
        crate::preprocess::normalise::normalise_impl(
            value, valid, width, height, l_patch, gamma, scratch, out,
        )
    }

    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    /// # Safety
    /// The processor must support AVX2 and FMA.
    pub unsafe fn normalise_avx2(
        value: &[u16],
        valid: &[u8],
        width: usize,
        height: usize,
        l_patch: usize,
        gamma: f32,
        scratch: &mut crate::preprocess::NormaliseScratch,
        out: &mut Vec<u8>,
    ) {
        crate::preprocess::normalise::normalise_impl(
            value, valid, width, height, l_patch, gamma, scratch, out,
        )
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::skip;
    use super::x86;
    use crate::cpu::Features;
    use crate::preprocess::normalise::{output_row, prefix_row};
    use crate::preprocess::tests::{output_row_case, prefix_case, reference_output_row};

    #[test]
    fn the_avx2_output_row_gives_the_scalar_bytes() {
        if !Features::detected().avx2 {
            return skip("output_row_avx2");
        }
        let case = output_row_case();
        let (vals, oks, vs, vc) = &case;
        let n = vals.len();
        for gamma in [0.5f32, 2.0, 7.3] {
            let mut fast = vec![9u8; n];
            // SAFETY: AVX2 was detected above.
            let done = unsafe { x86::output_row_avx2(vals, oks, vs, vc, gamma, &mut fast) };
            assert_eq!(done, n / 8 * 8);
            let slow = reference_output_row(&case, gamma);
            assert_eq!(fast[..done], slow[..done], "gamma {gamma}");
            // And the dispatching row (vector head, scalar tail) equals it whole.
            let mut whole = vec![9u8; n];
            output_row(vals, oks, vs, vc, gamma, &mut whole);
            assert_eq!(whole, slow, "gamma {gamma}");
        }
    }

    #[test]
    fn the_avx512_prefix_sums_are_the_scalar_integers() {
        if !Features::detected().avx512f {
            return skip("prefix_row_avx512");
        }
        let mut rng = crate::rng::Rng::new(4);
        for n in [0, 1, 15, 16, 17, 47, 48, 700] {
            let (vals, oks) = prefix_case(&mut rng, n);
            let (mut ps, mut pc) = (vec![0u32; n], vec![0u32; n]);
            // SAFETY: AVX-512F was detected above.
            let (done, s_end, c_end) =
                unsafe { x86::prefix_row_avx512(&vals, &oks, &mut ps, &mut pc) };
            assert_eq!(done, n / 16 * 16);
            let (mut s, mut c) = (0u32, 0u32);
            for i in 0..done {
                s += if oks[i] != 0 { vals[i] as u32 } else { 0 };
                c += oks[i] as u32;
                assert_eq!((ps[i], pc[i]), (s, c), "n={n}, i={i}");
            }
            assert_eq!((s_end, c_end), (s, c), "n={n}");
            let (mut ps2, mut pc2) = (vec![0u32; n], vec![0u32; n]);
            prefix_row(&vals, &oks, &mut ps2, &mut pc2);
            assert_eq!(ps2[..done], ps[..done]);
        }
    }
}
