//! The accordance rule's AVX2 kernel and its safe entry point (chosen at run time by
//! [`crate::cpu::features`]; `TIMTAM_SCALAR=1` forces the scalar rule). The kernel gives
//! the scalar rule's bytes; the test below calls both directly.
#![allow(unsafe_code)]

use super::AccordRule;

/// Applies the rule to a row with the AVX2 kernel where the processor has it; false
/// (nothing done) where it has not.
pub(super) fn accord_row(
    ms: &mut [u8],
    vs: &mut [u8],
    ws: &mut [u16],
    values: &[u8],
    valids: &[u8],
    rule: AccordRule,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2_fma() {
        // SAFETY: the processor has AVX2 and FMA (detected by `cpu::features`).
        unsafe { x86::accord_row_avx2(ms, vs, ws, values, valids, rule) };
        return true;
    }
    let _ = (ms, vs, ws, values, valids, rule);
    false
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx2,fma")]
    /// [`super::super::accord_row`] sixteen pixels at a time: the weighted mean in `f32` (exact here:
    /// `m * w + i < 2^24`, and the quotient rounds correctly for `w < 16 000`, see
    /// [`super::super::accord_row`]); a block holding a larger weight, and the tail, go to the scalar rule.
    ///
    /// # Safety
    /// The processor must support AVX2 and FMA.
    pub unsafe fn accord_row_avx2(
        ms: &mut [u8],
        vs: &mut [u8],
        ws: &mut [u16],
        values: &[u8],
        valids: &[u8],
        rule: super::super::AccordRule,
    ) {
        let n = super::super::run_len(ms, vs, ws, values, valids);
        let dark = _mm_set1_epi8(rule.dark_max as i8);
        let bright = _mm_set1_epi8(rule.bright_min as i8);
        let zero8 = _mm_setzero_si128();
        let neutral = _mm_set1_epi8(super::super::I0 as u8 as i8);
        let one16 = _mm256_set1_epi16(1);
        let big = _mm256_set1_epi16(16_000);
        let half = _mm256_set1_ps(0.5);
        let one_ps = _mm256_set1_ps(1.0);
        let mut k = 0;
        while k + 16 <= n {
            // SAFETY: k + 16 <= n, the length of every slice.
            let (m, v, w, i, ok) = unsafe {
                (
                    _mm_loadu_si128(ms.as_ptr().add(k) as *const __m128i),
                    _mm_loadu_si128(vs.as_ptr().add(k) as *const __m128i),
                    _mm256_loadu_si256(ws.as_ptr().add(k) as *const __m256i),
                    _mm_loadu_si128(values.as_ptr().add(k) as *const __m128i),
                    _mm_loadu_si128(valids.as_ptr().add(k) as *const __m128i),
                )
            };
            // Some w >= 16 000 (unsigned): max(w, 16 000) == w.
            let large = _mm256_cmpeq_epi16(_mm256_max_epu16(w, big), w);
            if _mm256_movemask_epi8(large) != 0 {
                super::super::accord_row(
                    &mut ms[k..k + 16],
                    &mut vs[k..k + 16],
                    &mut ws[k..k + 16],
                    &values[k..k + 16],
                    &valids[k..k + 16],
                    rule,
                );
                k += 16;
                continue;
            }
            let is_dark = |x| _mm_cmpeq_epi8(_mm_min_epu8(x, dark), x);
            let is_bright = |x| _mm_cmpeq_epi8(_mm_max_epu8(x, bright), x);
            let disagree = _mm_or_si128(
                _mm_and_si128(is_dark(i), is_bright(m)),
                _mm_and_si128(is_bright(i), is_dark(m)),
            );
            // The weighted mean, eight lanes at a time.
            let m16 = _mm256_cvtepu8_epi16(m);
            let i16v = _mm256_cvtepu8_epi16(i);
            let mean_half = |m16: __m128i, w16: __m128i, i16v: __m128i| {
                let m32 = _mm256_cvtepu16_epi32(m16);
                let w32 = _mm256_cvtepu16_epi32(w16);
                let i32v = _mm256_cvtepu16_epi32(i16v);
                let sum = _mm256_add_epi32(_mm256_mullo_epi32(m32, w32), i32v);
                let q = _mm256_div_ps(
                    _mm256_cvtepi32_ps(sum),
                    _mm256_add_ps(_mm256_cvtepi32_ps(w32), one_ps),
                );
                _mm256_cvttps_epi32(_mm256_add_ps(q, half))
            };
            let lo = mean_half(
                _mm256_castsi256_si128(m16),
                _mm256_castsi256_si128(w),
                _mm256_castsi256_si128(i16v),
            );
            let hi = mean_half(
                _mm256_extracti128_si256::<1>(m16),
                _mm256_extracti128_si256::<1>(w),
                _mm256_extracti128_si256::<1>(i16v),
            );
            // Pack 16 u32 means to u8 (they are at most 255), in order.
            let packed16 = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(lo, hi));
            let mean = _mm_packus_epi16(
                _mm256_castsi256_si128(packed16),
                _mm256_extracti128_si256::<1>(packed16),
            );
            let first = _mm_cmpeq_epi8(v, zero8);
            let take = _mm_xor_si128(_mm_cmpeq_epi8(ok, zero8), _mm_set1_epi8(-1));
            // M: first visit -> I; disagreement -> I0; else the mean.
            let agreed_m = _mm_blendv_epi8(mean, neutral, disagree);
            let new_m = _mm_blendv_epi8(agreed_m, i, first);
            // W: first visit -> 1; disagreement -> 0; else w + 1 (saturating).
            let first16 = _mm256_cvtepi8_epi16(first);
            let disagree16 = _mm256_cvtepi8_epi16(disagree);
            let take16 = _mm256_cvtepi8_epi16(take);
            let agreed_w = _mm256_andnot_si256(disagree16, _mm256_adds_epu16(w, one16));
            let new_w = _mm256_blendv_epi8(agreed_w, one16, first16);
            let out_m = _mm_blendv_epi8(m, new_m, take);
            let out_v = _mm_blendv_epi8(v, _mm_set1_epi8(1), take);
            let out_w = _mm256_blendv_epi8(w, new_w, take16);
            // SAFETY: as for the loads.
            unsafe {
                _mm_storeu_si128(ms.as_mut_ptr().add(k) as *mut __m128i, out_m);
                _mm_storeu_si128(vs.as_mut_ptr().add(k) as *mut __m128i, out_v);
                _mm256_storeu_si256(ws.as_mut_ptr().add(k) as *mut __m256i, out_w);
            }
            k += 16;
        }
        super::super::accord_row(
            &mut ms[k..n],
            &mut vs[k..n],
            &mut ws[k..n],
            &values[k..n],
            &valids[k..n],
            rule,
        )
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::{AccordRule, accord_row as scalar_row};
    use super::x86;

    #[test]
    fn the_avx2_kernel_gives_the_scalar_rule_s_bytes() {
        if !crate::cpu::Features::detected().avx2_fma() {
            eprintln!("accord_row_avx2: the processor lacks AVX2/FMA; not tested here");
            return;
        }
        let mut rng = crate::rng::Rng::new(23);
        for tau in [0.0, 10.0, 60.0] {
            let rule = AccordRule::new(tau);
            for n in [0usize, 1, 15, 16, 17, 31, 1000, 4099] {
                let ms: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 256) as u8).collect();
                let vs: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.2) as u8).collect();
                let ws: Vec<u16> = (0..n)
                    .map(|k| match k % 9 {
                        0 => u16::MAX,
                        1 => 15_999,
                        2 => 16_000,
                        _ => (rng.next_u64() % 400) as u16,
                    })
                    .collect();
                let values: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 256) as u8).collect();
                let valids: Vec<u8> = (0..n).map(|_| (rng.uniform() > 0.1) as u8).collect();
                let (mut fm, mut fv, mut fw) = (ms.clone(), vs.clone(), ws.clone());
                // SAFETY: AVX2 and FMA were detected above.
                unsafe { x86::accord_row_avx2(&mut fm, &mut fv, &mut fw, &values, &valids, rule) };
                let (mut sm, mut sv, mut sw) = (ms, vs, ws);
                scalar_row(&mut sm, &mut sv, &mut sw, &values, &valids, rule);
                assert_eq!((fm, fv, fw), (sm, sv, sw), "tau {tau}, {n} pixels");
            }
        }
    }
}
