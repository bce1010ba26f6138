//! The relief tracker's vector kernel (x86-64: AVX2) and the safe entry point that
//! chooses it at run time ([`crate::cpu::features`]; `TIMTAM_SCALAR=1` forces the
//! scalar code). The kernel does the same operations in the same order as
//! [`super::windows::step_sums_scalar`], four lanes a vector, so the same bits; the test
//! below calls both and compares.
#![allow(unsafe_code)]

use super::windows::step_sums_scalar;

/// A Lucas–Kanade step's sums over a window's entries ([`step_sums_scalar`]), four
/// entries a vector where the processor has AVX2.
#[inline]
pub(super) fn step_sums(
    under: &[f64],
    wide: usize,
    template: [&[f64]; 4],
    weights: [f64; 4],
) -> [f64; 5] {
    #[cfg(target_arch = "x86_64")]
    {
        let len = template[0].len();
        let fits = template.iter().all(|s| s.len() == len) && under.len() > len + wide;
        if fits && crate::cpu::features().avx2 {
            // SAFETY: the processor has AVX2 (detected by `cpu::features`), and the
            // slices are as long as the kernel reads.
            return unsafe { x86::step_sums_avx2(under, wide, template, weights) };
        }
    }
    step_sums_scalar(under, wide, template, weights)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::super::windows::{LANES, add_lanes, step_sums_rest};
    use std::arch::x86_64::*;

    /// [`super::step_sums_scalar`] with each lane in a vector's lane: the same
    /// products and additions in the same order (nothing fused).
    ///
    /// # Safety
    /// The processor must support AVX2; the four template slices have one length `len`
    /// and `under` at least `len + wide + 1` entries.
    #[target_feature(enable = "avx2")]
    pub unsafe fn step_sums_avx2(
        under: &[f64],
        wide: usize,
        [t, gx, gy, mask]: [&[f64]; 4],
        [w00, w10, w01, w11]: [f64; 4],
    ) -> [f64; 5] {
        let len = t.len();
        let steps = len / LANES;
        let (v00, v10) = (_mm256_set1_pd(w00), _mm256_set1_pd(w10));
        let (v01, v11) = (_mm256_set1_pd(w01), _mm256_set1_pd(w11));
        let mut acc = [_mm256_setzero_pd(); 5];
        let (u, pt, pgx, pgy, pm) = (
            under.as_ptr(),
            t.as_ptr(),
            gx.as_ptr(),
            gy.as_ptr(),
            mask.as_ptr(),
        );
        for i in 0..steps {
            let k = i * LANES;
            // SAFETY: `k + 3 < len`, so the template's four entries from `k` are in
            // their slices and `under`'s from `k + wide + 1` in its (the caller's).
            let (a, b, c, d, tk, gxk, gyk, mk) = unsafe {
                (
                    _mm256_loadu_pd(u.add(k)),
                    _mm256_loadu_pd(u.add(k + 1)),
                    _mm256_loadu_pd(u.add(k + wide)),
                    _mm256_loadu_pd(u.add(k + wide + 1)),
                    _mm256_loadu_pd(pt.add(k)),
                    _mm256_loadu_pd(pgx.add(k)),
                    _mm256_loadu_pd(pgy.add(k)),
                    _mm256_loadu_pd(pm.add(k)),
                )
            };
            let v = _mm256_add_pd(
                _mm256_add_pd(
                    _mm256_add_pd(_mm256_mul_pd(v00, a), _mm256_mul_pd(v10, b)),
                    _mm256_mul_pd(v01, c),
                ),
                _mm256_mul_pd(v11, d),
            );
            let seen = _mm256_mul_pd(mk, v);
            acc[0] = _mm256_add_pd(acc[0], seen);
            acc[1] = _mm256_add_pd(acc[1], _mm256_mul_pd(seen, v));
            acc[2] = _mm256_add_pd(acc[2], _mm256_mul_pd(v, tk));
            acc[3] = _mm256_add_pd(acc[3], _mm256_mul_pd(v, gxk));
            acc[4] = _mm256_add_pd(acc[4], _mm256_mul_pd(v, gyk));
        }
        let mut sums = acc.map(|a| {
            let mut lanes = [0.0f64; LANES];
            // SAFETY: `lanes` holds four `f64`s.
            unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), a) };
            add_lanes(lanes)
        });
        step_sums_rest(
            under,
            wide,
            [t, gx, gy, mask],
            [w00, w10, w01, w11],
            steps * LANES,
            &mut sums,
        );
        sums
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::cpu::Features;

    #[test]
    fn the_avx2_step_sums_give_the_scalar_bits() {
        if !Features::detected().avx2 {
            eprintln!("the processor lacks AVX2; the vector kernel is not tested here");
            return;
        }
        let mut rng = crate::rng::Rng::new(5);
        for side in [7usize, 13, 3, 5] {
            let wide = side + 1;
            let len = side * wide - 1;
            let under: Vec<f64> = (0..wide * wide)
                .map(|_| (rng.uniform() * 255.0).round())
                .collect();
            let field = |rng: &mut crate::rng::Rng| -> Vec<f64> {
                (0..len)
                    .map(|k| {
                        if k % wide == side {
                            0.0
                        } else {
                            rng.uniform() * 80.0 - 40.0
                        }
                    })
                    .collect()
            };
            let (t, gx, gy) = (field(&mut rng), field(&mut rng), field(&mut rng));
            let mask: Vec<f64> = (0..len)
                .map(|k| if k % wide == side { 0.0 } else { 1.0 })
                .collect();
            let (tc, tq) = (rng.uniform(), rng.uniform());
            let weights = [
                (1.0 - tc) * (1.0 - tq),
                tc * (1.0 - tq),
                (1.0 - tc) * tq,
                tc * tq,
            ];
            let template = [&t[..], &gx[..], &gy[..], &mask[..]];
            let scalar = step_sums_scalar(&under, wide, template, weights);
            // SAFETY: the processor has AVX2; the slices are as long as it reads.
            let vector = unsafe { x86::step_sums_avx2(&under, wide, template, weights) };
            assert_eq!(
                scalar.map(f64::to_bits),
                vector.map(f64::to_bits),
                "side {side}"
            );
            assert!(
                scalar.iter().all(|s| s.is_finite() && *s != 0.0),
                "{scalar:?}"
            );
        }
    }
}
