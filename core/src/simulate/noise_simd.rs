//! The noise's vector kernels (x86-64 AVX2, four samples at a time) and the safe entry
//! points that choose them at run time ([`crate::cpu::features`]; `TIMTAM_SCALAR=1`
//! forces the scalar code). Each kernel does the operations of its scalar counterpart in
//! [`super::noise`] in the same order, without fused multiply-adds, so the bits agree;
//! the tests there compare them. Each entry point returns how many samples it drew (a
//! multiple of four); the caller draws the rest.
#![allow(unsafe_code)]

use super::noise::Seeds;

/// [`super::noise::perlin_batch`]'s vector part.
pub(super) fn perlin_batch(
    seeds: Seeds,
    xs: &[f64],
    ys: &[f64],
    scale: f64,
    out: &mut [f64],
) -> usize {
    if crate::cpu::features().avx2 {
        perlin_batch_detected(seeds, xs, ys, scale, out)
    } else {
        0
    }
}

/// [`perlin_batch`] on whatever the processor has, whatever `TIMTAM_SCALAR` says.
pub(super) fn perlin_batch_detected(
    seeds: Seeds,
    xs: &[f64],
    ys: &[f64],
    scale: f64,
    out: &mut [f64],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::Features::detected().avx2 {
        // SAFETY: the processor has AVX2 (detected just above).
        return unsafe { x86::perlin_batch_avx2(seeds, xs, ys, scale, out) };
    }
    let _ = (seeds, xs, ys, scale, out);
    0
}

/// [`super::noise::worley_batch`]'s vector part.
pub(super) fn worley_batch(
    seed: u32,
    xs: &[f64],
    ys: &[f64],
    scale: f64,
    f1: &mut [f64],
    f2: &mut [f64],
    id: &mut [u32],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2 {
        // SAFETY: the processor has AVX2 (detected by `cpu::features`).
        return unsafe { x86::worley_batch_avx2(seed, xs, ys, scale, f1, f2, id) };
    }
    let _ = (seed, xs, ys, scale, f1, f2, id);
    0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::super::noise::{
        GRADIENT_X, GRADIENT_Y, HASH_MIX_1, HASH_MIX_2, HASH_X, HASH_Y, Seeds, hash,
    };
    use std::arch::x86_64::*;

    /// [`super::super::noise::hash`] of four cells.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn hash4(seed: __m128i, ix: __m128i, iy: __m128i) -> __m128i {
        let mut h = _mm_xor_si128(
            _mm_xor_si128(seed, _mm_mullo_epi32(ix, _mm_set1_epi32(HASH_X as i32))),
            _mm_mullo_epi32(iy, _mm_set1_epi32(HASH_Y as i32)),
        );
        h = _mm_xor_si128(h, _mm_srli_epi32::<15>(h));
        h = _mm_mullo_epi32(h, _mm_set1_epi32(HASH_MIX_1 as i32));
        h = _mm_xor_si128(h, _mm_srli_epi32::<12>(h));
        h = _mm_mullo_epi32(h, _mm_set1_epi32(HASH_MIX_2 as i32));
        _mm_xor_si128(h, _mm_srli_epi32::<15>(h))
    }

    /// The eight gradients' components as two registers of four (`[0..4]`, `[4..8]`).
    #[derive(Clone, Copy)]
    struct Gradients {
        x: [__m256i; 2],
        y: [__m256i; 2],
    }

    impl Gradients {
        #[inline]
        #[target_feature(enable = "avx2")]
        fn new() -> Gradients {
            let four = |t: &[f64; 8], half: usize| {
                _mm256_castpd_si256(_mm256_setr_pd(
                    t[4 * half],
                    t[4 * half + 1],
                    t[4 * half + 2],
                    t[4 * half + 3],
                ))
            };
            Gradients {
                x: [four(&GRADIENT_X, 0), four(&GRADIENT_X, 1)],
                y: [four(&GRADIENT_Y, 0), four(&GRADIENT_Y, 1)],
            }
        }

        /// The gradients of four hashed cells: the tables looked up by shuffles (a
        /// gather is slow on some processors).
        #[inline]
        #[target_feature(enable = "avx2")]
        fn of(&self, h: __m128i) -> (__m256d, __m256d) {
            let g = _mm_and_si128(h, _mm_set1_epi32(7));
            // The doubles' dword indices within a register: 2k and 2k + 1 for k = g & 3.
            let k2 =
                _mm256_slli_epi64::<1>(_mm256_cvtepu32_epi64(_mm_and_si128(g, _mm_set1_epi32(3))));
            let dwords = _mm256_or_si256(
                k2,
                _mm256_slli_epi64::<32>(_mm256_add_epi64(k2, _mm256_set1_epi64x(1))),
            );
            let upper = _mm256_cvtepi32_epi64(_mm_cmpgt_epi32(g, _mm_set1_epi32(3)));
            let pick = |t: &[__m256i; 2]| {
                _mm256_castsi256_pd(_mm256_blendv_epi8(
                    _mm256_permutevar8x32_epi32(t[0], dwords),
                    _mm256_permutevar8x32_epi32(t[1], dwords),
                    upper,
                ))
            };
            (pick(&self.x), pick(&self.y))
        }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn fade4(t: __m256d) -> __m256d {
        let inner = _mm256_add_pd(
            _mm256_mul_pd(
                t,
                _mm256_sub_pd(_mm256_mul_pd(t, _mm256_set1_pd(6.0)), _mm256_set1_pd(15.0)),
            ),
            _mm256_set1_pd(10.0),
        );
        _mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(t, t), t), inner)
    }

    /// The gradients at the four corners of the lattice cells of four samples, in the
    /// order `(0, 0)`, `(1, 0)`, `(0, 1)`, `(1, 1)`: x and y components.
    #[derive(Clone, Copy)]
    struct Corners([(__m256d, __m256d); 4]);

    impl Corners {
        /// Each lane's own cell, hashed.
        #[inline]
        #[target_feature(enable = "avx2")]
        fn hashed(gradients: &Gradients, seed: __m128i, ix: __m128i, iy: __m128i) -> Corners {
            let one = _mm_set1_epi32(1);
            let (ix1, iy1) = (_mm_add_epi32(ix, one), _mm_add_epi32(iy, one));
            Corners([
                gradients.of(hash4(seed, ix, iy)),
                gradients.of(hash4(seed, ix1, iy)),
                gradients.of(hash4(seed, ix, iy1)),
                gradients.of(hash4(seed, ix1, iy1)),
            ])
        }

        /// One cell for all four lanes, hashed once.
        #[inline]
        #[target_feature(enable = "avx2")]
        fn of_cell(seed: u32, ix: i32, iy: i32) -> Corners {
            let corner = |cx: i32, cy: i32| {
                let g = (hash(seed, cx, cy) & 7) as usize;
                (_mm256_set1_pd(GRADIENT_X[g]), _mm256_set1_pd(GRADIENT_Y[g]))
            };
            let (ix1, iy1) = (ix.wrapping_add(1), iy.wrapping_add(1));
            Corners([
                corner(ix, iy),
                corner(ix1, iy),
                corner(ix, iy1),
                corner(ix1, iy1),
            ])
        }
    }

    /// A gradient dotted with `(dx, dy)`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn dot4((gx, gy): (__m256d, __m256d), dx: __m256d, dy: __m256d) -> __m256d {
        _mm256_add_pd(_mm256_mul_pd(gx, dx), _mm256_mul_pd(gy, dy))
    }

    /// [`super::super::noise::perlin`] of four samples at `(fx, fy)` within their cells.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn perlin4(corners: &Corners, fx: __m256d, fy: __m256d) -> __m256d {
        let ones = _mm256_set1_pd(1.0);
        let (fx1, fy1) = (_mm256_sub_pd(fx, ones), _mm256_sub_pd(fy, ones));
        let (u, v) = (fade4(fx), fade4(fy));
        let [g00, g10, g01, g11] = corners.0;
        let n00 = dot4(g00, fx, fy);
        let n10 = dot4(g10, fx1, fy);
        let n01 = dot4(g01, fx, fy1);
        let n11 = dot4(g11, fx1, fy1);
        let a = _mm256_add_pd(n00, _mm256_mul_pd(u, _mm256_sub_pd(n10, n00)));
        let b = _mm256_add_pd(n01, _mm256_mul_pd(u, _mm256_sub_pd(n11, n01)));
        _mm256_mul_pd(
            _mm256_set1_pd(1.4),
            _mm256_add_pd(a, _mm256_mul_pd(v, _mm256_sub_pd(b, a))),
        )
    }

    /// # Safety
    /// The processor must have AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn perlin_batch_avx2(
        seeds: Seeds,
        xs: &[f64],
        ys: &[f64],
        scale: f64,
        out: &mut [f64],
    ) -> usize {
        let n = out.len().min(xs.len()).min(ys.len()) / 4 * 4;
        let s = _mm256_set1_pd(scale);
        let gradients = Gradients::new();
        // Neighbouring samples mostly share a cell at the coarser scales: the last
        // cell's corners, kept while a whole group of four lies in it.
        let mut last: Option<((i32, i32), Corners)> = None;
        let mut i = 0;
        while i < n {
            let x = _mm256_div_pd(load(&xs[i..i + 4]), s);
            let y = _mm256_div_pd(load(&ys[i..i + 4]), s);
            let (x0, y0) = (_mm256_floor_pd(x), _mm256_floor_pd(y));
            let (fx, fy) = (_mm256_sub_pd(x, x0), _mm256_sub_pd(y, y0));
            // Exact: the floors are whole numbers.
            let (ix, iy) = (_mm256_cvttpd_epi32(x0), _mm256_cvttpd_epi32(y0));
            let corners = match seeds {
                Seeds::One(seed) => {
                    let cell = (_mm_cvtsi128_si32(ix), _mm_cvtsi128_si32(iy));
                    let one_cell = _mm_movemask_epi8(_mm_and_si128(
                        _mm_cmpeq_epi32(ix, _mm_set1_epi32(cell.0)),
                        _mm_cmpeq_epi32(iy, _mm_set1_epi32(cell.1)),
                    )) == 0xffff;
                    if !one_cell {
                        Corners::hashed(&gradients, _mm_set1_epi32(seed as i32), ix, iy)
                    } else {
                        match last {
                            Some((at, corners)) if at == cell => corners,
                            _ => {
                                last.insert((cell, Corners::of_cell(seed, cell.0, cell.1)))
                                    .1
                            }
                        }
                    }
                }
                Seeds::Each(each) => {
                    let seed = _mm_set_epi32(
                        each[i + 3] as i32,
                        each[i + 2] as i32,
                        each[i + 1] as i32,
                        each[i] as i32,
                    );
                    Corners::hashed(&gradients, seed, ix, iy)
                }
            };
            store(&mut out[i..i + 4], perlin4(&corners, fx, fy));
            i += 4;
        }
        n
    }

    /// [`super::super::noise::unit`] of four hashes.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn unit4(h: __m128i) -> __m256d {
        // u32 to f64, exactly: the low 31 bits and the top bit apart.
        let low = _mm256_cvtepi32_pd(_mm_and_si128(h, _mm_set1_epi32(i32::MAX)));
        let top = _mm256_cvtepi32_pd(_mm_srli_epi32::<31>(h));
        let value = _mm256_add_pd(low, _mm256_mul_pd(top, _mm256_set1_pd(2_147_483_648.0)));
        _mm256_mul_pd(value, _mm256_set1_pd(1.0 / 4_294_967_296.0))
    }

    /// # Safety
    /// The processor must have AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn worley_batch_avx2(
        seed: u32,
        xs: &[f64],
        ys: &[f64],
        scale: f64,
        f1_out: &mut [f64],
        f2_out: &mut [f64],
        id_out: &mut [u32],
    ) -> usize {
        let n = f1_out
            .len()
            .min(f2_out.len())
            .min(id_out.len())
            .min(xs.len())
            .min(ys.len())
            / 4
            * 4;
        let s = _mm256_set1_pd(scale);
        let seed4 = _mm_set1_epi32(seed as i32);
        let (five, nine) = (_mm_set1_epi32(5), _mm_set1_epi32(9));
        let mut i = 0;
        while i < n {
            let x = _mm256_div_pd(load(&xs[i..i + 4]), s);
            let y = _mm256_div_pd(load(&ys[i..i + 4]), s);
            let (ix, iy) = (
                _mm256_cvttpd_epi32(_mm256_floor_pd(x)),
                _mm256_cvttpd_epi32(_mm256_floor_pd(y)),
            );
            let mut f1 = _mm256_set1_pd(f64::MAX);
            let mut f2 = _mm256_set1_pd(f64::MAX);
            let mut id = _mm_setzero_si128();
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let cx = _mm_add_epi32(ix, _mm_set1_epi32(dx));
                    let cy = _mm_add_epi32(iy, _mm_set1_epi32(dy));
                    let h = hash4(seed4, cx, cy);
                    let px = _mm256_add_pd(_mm256_cvtepi32_pd(cx), unit4(h));
                    let py = _mm256_add_pd(_mm256_cvtepi32_pd(cy), unit4(hash4(h, five, nine)));
                    let (ex, ey) = (_mm256_sub_pd(px, x), _mm256_sub_pd(py, y));
                    let d =
                        _mm256_sqrt_pd(_mm256_add_pd(_mm256_mul_pd(ex, ex), _mm256_mul_pd(ey, ey)));
                    let nearer = _mm256_cmp_pd::<_CMP_LT_OQ>(d, f1);
                    let second = _mm256_cmp_pd::<_CMP_LT_OQ>(d, f2);
                    // if d < f1 { f2 = f1; f1 = d; id = h } else if d < f2 { f2 = d }
                    f2 = _mm256_blendv_pd(_mm256_blendv_pd(f2, d, second), f1, nearer);
                    f1 = _mm256_blendv_pd(f1, d, nearer);
                    let nearer_id = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
                        _mm256_castpd_si256(nearer),
                        _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6),
                    ));
                    id = _mm_blendv_epi8(id, h, nearer_id);
                }
            }
            store(&mut f1_out[i..i + 4], f1);
            store(&mut f2_out[i..i + 4], f2);
            let mut ids = [0u32; 4];
            // SAFETY: `ids` holds 16 bytes.
            unsafe { _mm_storeu_si128(ids.as_mut_ptr().cast(), id) };
            id_out[i..i + 4].copy_from_slice(&ids);
            i += 4;
        }
        n
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(four: &[f64]) -> __m256d {
        debug_assert!(four.len() >= 4);
        // SAFETY: the callers pass four values.
        unsafe { _mm256_loadu_pd(four.as_ptr()) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(four: &mut [f64], v: __m256d) {
        debug_assert!(four.len() >= 4);
        // SAFETY: the callers pass room for four values.
        unsafe { _mm256_storeu_pd(four.as_mut_ptr(), v) }
    }
}
