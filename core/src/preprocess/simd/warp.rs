//! The warp's vector kernels: the pinhole projection of rows and points, the lens
//! tables' lookup, and the bilinear gather of a row of samples, each behind an entry
//! point that picks the widest instruction set the processor has.
#![allow(unsafe_code)]

use crate::preprocess::warp::{PinholeDirect, ProjectionTable, TableRow};

/// The pinhole projection of a row of ceiling points, compiled for the widest
/// instruction set the processor has.
pub(in crate::preprocess) fn project_pinhole_row(
    d: &PinholeDirect,
    start: [f64; 2],
    step: [f64; 2],
    us: &mut [f32],
    vs: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        let f = crate::cpu::features();
        if f.avx512f {
            // SAFETY: the processor has AVX-512F (detected by `cpu::features`).
            return unsafe { x86::project_pinhole_avx512(d, start, step, us, vs) };
        }
        if f.avx2_fma() {
            // SAFETY: the processor has AVX2 and FMA (detected by `cpu::features`).
            return unsafe { x86::project_pinhole_avx2(d, start, step, us, vs) };
        }
    }
    crate::preprocess::warp::project_pinhole(d, start, step, us, vs)
}

/// The pinhole projection of ceiling points one by one (the back's points, each at its
/// own height: not a row), compiled for the widest instruction set the processor has.
pub(in crate::preprocess) fn project_pinhole_points(
    d: &PinholeDirect,
    xs: &[f64],
    ys: &[f64],
    us: &mut [f32],
    vs: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx512f {
        // SAFETY: the processor has AVX-512F (detected by `cpu::features`).
        return unsafe { x86::project_pinhole_points_avx512(d, xs, ys, us, vs) };
    }
    crate::cpu::compiled_for_vectors(
        #[inline(always)]
        || crate::preprocess::warp::project_pinhole_points(d, xs, ys, us, vs),
    )
}

/// The leading points of `(xs, ys)` looked up in a lens's table
/// ([`ProjectionTable::lookup`] of each), four at a time where the processor has AVX2:
/// how many it did (the rest are the caller's).
pub(in crate::preprocess) fn lookup_points_head(
    table: &ProjectionTable,
    xs: &[f64],
    ys: &[f64],
    us: &mut [f32],
    vs: &mut [f32],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2 {
        // SAFETY: the processor has AVX2 (detected by `cpu::features`).
        return unsafe { x86::lookup_points_avx2(table, xs, ys, us, vs) };
    }
    let _ = (table, xs, ys, us, vs);
    0
}

/// The leading columns of a row of ceiling points looked up in a lens's table
/// ([`ProjectionTable::lookup_node`] of each column of `row`), eight at a time where
/// the processor has AVX2: how many it did (the rest are the caller's).
pub(in crate::preprocess) fn lookup_row_head(
    table: &ProjectionTable,
    row: &TableRow,
    us: &mut [f32],
    vs: &mut [f32],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2 {
        // SAFETY: the processor has AVX2 (detected by `cpu::features`).
        return unsafe { x86::lookup_row_avx2(table, row, us, vs) };
    }
    let _ = (table, row, us, vs);
    0
}

/// The leading columns of a row of bilinear samples, eight at a time where the
/// processor has AVX2 and FMA; returns how many it did. The kernel computes each
/// interpolation as a fused multiply-add where the scalar code rounds the product
/// first: a sample may differ from the scalar one by one step of the 8.8 fixed point
/// (1/256 of a grey level; tested), never more.
pub(in crate::preprocess) fn gather_row_head(
    src: &[u16],
    iw: usize,
    ih: usize,
    us: &[f32],
    vs: &[f32],
    out: &mut [u16],
    ok: &mut [u8],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::features().avx2_fma()
        && iw >= 2
        && ih >= 2
        && src.len() == iw * ih
        && iw * ih < i32::MAX as usize / 2
        && us.len() == vs.len()
        && out.len() >= us.len()
        && ok.len() >= us.len()
    {
        // SAFETY: AVX2 and FMA are present, the image is exactly iw × ih (both at least
        // 2) and small enough for 32-bit offsets, and the outputs cover every column.
        return unsafe { x86::gather_row_avx2(src, iw, ih, us, vs, out, ok) };
    }
    let _ = (src, iw, ih, us, vs, out, ok);
    0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Four lanes' pixels from their cells of `table` (the interpolation of
    /// [`crate::preprocess::warp::ProjectionTable::lookup`], in the same order): `at` each
    /// lane's first node, `pairs` the fractions along x and y and the mask, each lane's
    /// on both of its `(u, v)` lanes; the `u`s stored at `us`, the `v`s at `vs`, NaN
    /// where the mask is off. Each lane's cell is read as two rows of two neighbouring
    /// nodes, one 16-byte load a row (faster than gathering the four nodes).
    ///
    /// # Safety
    /// The processor must support AVX2; `at[k] + nx + 1 < nx ny` for every lane whose
    /// mask is on and `at[k] == 0` for the others (which read the first cell, a table
    /// being at least 2 × 2); `us` and `vs` hold four `f32`s each.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn interpolate_four(
        table: &super::ProjectionTable,
        at: [i32; 4],
        pairs: [__m256; 3],
        us: *mut f32,
        vs: *mut f32,
    ) {
        let [fx, fy, ok] = pairs;
        let (uv, nx) = (table.uv.as_ptr().cast::<f32>(), table.nx);
        let cell = |k: usize| {
            // SAFETY: the caller's: the lane's two rows of two nodes are in the table.
            unsafe {
                let first = uv.add(2 * at[k] as usize);
                (_mm_loadu_ps(first), _mm_loadu_ps(first.add(2 * nx)))
            }
        };
        // `[u_i v_i u_i+1 v_i+1]` of two lanes into `[u_i v_i]` of both and
        // `[u_i+1 v_i+1]` of both.
        let left = |p: __m128, q: __m128| {
            _mm_castpd_ps(_mm_unpacklo_pd(_mm_castps_pd(p), _mm_castps_pd(q)))
        };
        let right = |p: __m128, q: __m128| {
            _mm_castpd_ps(_mm_unpackhi_pd(_mm_castps_pd(p), _mm_castps_pd(q)))
        };
        let ((t0, b0), (t1, b1)) = (cell(0), cell(1));
        let ((t2, b2), (t3, b3)) = (cell(2), cell(3));
        let a = _mm256_set_m128(left(t2, t3), left(t0, t1));
        let b = _mm256_set_m128(right(t2, t3), right(t0, t1));
        let c = _mm256_set_m128(left(b2, b3), left(b0, b1));
        let d = _mm256_set_m128(right(b2, b3), right(b0, b1));
        let top = _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), fx));
        let bottom = _mm256_add_ps(c, _mm256_mul_ps(_mm256_sub_ps(d, c), fx));
        let out = _mm256_add_ps(top, _mm256_mul_ps(_mm256_sub_ps(bottom, top), fy));
        let out = _mm256_blendv_ps(_mm256_set1_ps(f32::NAN), out, ok);
        // The pairs split into `u`s and `v`s.
        let out = _mm256_permutevar8x32_ps(out, _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7));
        // SAFETY: the caller's: four `f32`s at each.
        unsafe {
            _mm_storeu_ps(us, _mm256_castps256_ps128(out));
            _mm_storeu_ps(vs, _mm256_extractf128_ps::<1>(out));
        }
    }

    /// [`crate::preprocess::warp::ProjectionTable::lookup`] of the points `(xs, ys)` four at
    /// a time, with the same operations in the same order (the coordinates in `f64`,
    /// the interpolation in `f32`, nothing fused), so the same bits; each lane reads
    /// its cell's four nodes as `(u, v)` pairs. Returns how many leading points it did.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn lookup_points_avx2(
        table: &super::ProjectionTable,
        xs: &[f64],
        ys: &[f64],
        us: &mut [f32],
        vs: &mut [f32],
    ) -> usize {
        let n = us.len().min(vs.len()).min(xs.len()).min(ys.len()) / 4 * 4;
        let (nx, ny) = (table.nx, table.ny);
        // The lanes index nodes as `i32`: the table must be addressable so, and hold
        // every node.
        if nx < 2
            || ny < 2
            || nx.saturating_mul(ny) >= i32::MAX as usize
            || table.uv.len() < nx * ny
        {
            return 0;
        }
        let (ox, oy) = (
            _mm256_set1_pd(table.origin_in_camera[0]),
            _mm256_set1_pd(table.origin_in_camera[1]),
        );
        let step_m = _mm256_set1_pd(table.step_m);
        let zero = _mm256_setzero_pd();
        // `ix + 1 < nx` for `ix = floor(gx)`, `gx >= 0`: `gx < nx - 1`.
        let (gx_end, gy_end) = (
            _mm256_set1_pd((nx - 1) as f64),
            _mm256_set1_pd((ny - 1) as f64),
        );
        let all = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
        let width = _mm_set1_epi32(nx as i32);
        // Each lane's fraction on both of its pair's lanes.
        let doubled = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
        let mut col = 0;
        while col < n {
            // SAFETY: `col + 4 <= n`, within both slices.
            let (x, y) = unsafe {
                (
                    _mm256_loadu_pd(xs.as_ptr().add(col)),
                    _mm256_loadu_pd(ys.as_ptr().add(col)),
                )
            };
            let mut ok = all;
            if let Some([x0, y0, x1, y1]) = table.crop {
                let inside = _mm256_and_pd(
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_GE_OQ>(x, _mm256_set1_pd(x0)),
                        _mm256_cmp_pd::<_CMP_LE_OQ>(x, _mm256_set1_pd(x1)),
                    ),
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_GE_OQ>(y, _mm256_set1_pd(y0)),
                        _mm256_cmp_pd::<_CMP_LE_OQ>(y, _mm256_set1_pd(y1)),
                    ),
                );
                ok = _mm256_and_pd(ok, inside);
            }
            if let Some(r) = table.radius_m {
                let r2 = _mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y));
                // Refused where `r2 > r * r` (so NaN passes here, and fails below).
                let far = _mm256_cmp_pd::<_CMP_GT_OQ>(r2, _mm256_set1_pd(r * r));
                ok = _mm256_andnot_pd(far, ok);
            }
            let gx = _mm256_div_pd(_mm256_sub_pd(x, ox), step_m);
            let gy = _mm256_div_pd(_mm256_sub_pd(y, oy), step_m);
            let within = _mm256_and_pd(
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(gx, zero),
                    _mm256_cmp_pd::<_CMP_GE_OQ>(gy, zero),
                ),
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_LT_OQ>(gx, gx_end),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(gy, gy_end),
                ),
            );
            ok = _mm256_and_pd(ok, within);
            // Off the table the lanes are zeroed before truncating (their results are
            // replaced by NaN below).
            let (gx, gy) = (_mm256_and_pd(gx, ok), _mm256_and_pd(gy, ok));
            let (ix, iy) = (_mm256_cvttpd_epi32(gx), _mm256_cvttpd_epi32(gy));
            let fx = _mm256_cvtpd_ps(_mm256_sub_pd(gx, _mm256_cvtepi32_pd(ix)));
            let fy = _mm256_cvtpd_ps(_mm256_sub_pd(gy, _mm256_cvtepi32_pd(iy)));
            let i = _mm_add_epi32(_mm_mullo_epi32(iy, width), ix);
            let mut at = [0i32; 4];
            // SAFETY: four `i32`s into four.
            unsafe { _mm_storeu_si128(at.as_mut_ptr().cast(), i) };
            // Each `f64` lane's mask is already on both of its pair's `f32` lanes.
            let (fx, fy, pair_ok) = (
                _mm256_permutevar8x32_ps(_mm256_castps128_ps256(fx), doubled),
                _mm256_permutevar8x32_ps(_mm256_castps128_ps256(fy), doubled),
                _mm256_castpd_ps(ok),
            );
            // SAFETY: `at` as `interpolate_four` needs it (`ix + 1 < nx`, `iy + 1 < ny`
            // checked above for the lanes on the table, 0 for the others), and
            // `col + 4 <= n`, within both rows.
            unsafe {
                interpolate_four(
                    table,
                    at,
                    [fx, fy, pair_ok],
                    us.as_mut_ptr().add(col),
                    vs.as_mut_ptr().add(col),
                )
            };
            col += 4;
        }
        n
    }

    /// [`crate::preprocess::warp::ProjectionTable::lookup_node`] eight columns at a time,
    /// with the same operations in the same order (nothing fused), so the same bits;
    /// each lane reads its cell's four nodes as `(u, v)` pairs. Returns how many
    /// leading columns it did.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn lookup_row_avx2(
        table: &super::ProjectionTable,
        row: &super::TableRow,
        us: &mut [f32],
        vs: &mut [f32],
    ) -> usize {
        let n = us.len().min(vs.len()) / 8 * 8;
        let (nx, ny) = (table.nx, table.ny);
        // The lanes index nodes as `i32` and count columns exactly in `f32`: the table
        // must be addressable so and hold every node, the row short enough.
        if nx < 2
            || ny < 2
            || nx.saturating_mul(ny) >= i32::MAX as usize
            || table.uv.len() < nx * ny
            || n >= 1 << 24
        {
            return 0;
        }
        let (g0x, g0y) = (_mm256_set1_ps(row.g0[0]), _mm256_set1_ps(row.g0[1]));
        let (dgx, dgy) = (_mm256_set1_ps(row.dg[0]), _mm256_set1_ps(row.dg[1]));
        let [x0, y0, x1, y1] = row.crop.map(|v| _mm256_set1_ps(v));
        let (ax, ay) = (_mm256_set1_ps(row.axis[0]), _mm256_set1_ps(row.axis[1]));
        let r2 = _mm256_set1_ps(row.r2);
        let zero = _mm256_setzero_ps();
        // `ix + 1 < nx` for `ix = trunc(gx)`, `gx >= 0`: `gx < nx - 1`.
        let (gx_end, gy_end) = (
            _mm256_set1_ps((nx - 1) as f32),
            _mm256_set1_ps((ny - 1) as f32),
        );
        let width = _mm256_set1_epi32(nx as i32);
        let iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        // Each of four lanes' values on two neighbouring lanes (`u` and `v`), for the
        // first four lanes and the last four.
        let doubled = [
            _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3),
            _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7),
        ];
        let mut col = 0;
        while col < n {
            let c = _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_set1_epi32(col as i32), iota));
            let gx = _mm256_add_ps(g0x, _mm256_mul_ps(c, dgx));
            let gy = _mm256_add_ps(g0y, _mm256_mul_ps(c, dgy));
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(gx, x0),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(gx, x1),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(gy, y0),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(gy, y1),
                ),
            );
            let (ex, ey) = (_mm256_sub_ps(gx, ax), _mm256_sub_ps(gy, ay));
            let far = _mm256_cmp_ps::<_CMP_GT_OQ>(
                _mm256_add_ps(_mm256_mul_ps(ex, ex), _mm256_mul_ps(ey, ey)),
                r2,
            );
            let within = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(gx, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(gy, zero),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LT_OQ>(gx, gx_end),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(gy, gy_end),
                ),
            );
            let ok = _mm256_andnot_ps(far, _mm256_and_ps(inside, within));
            // Off the table the lanes are zeroed before truncating (their results are
            // replaced by NaN below).
            let (gx, gy) = (_mm256_and_ps(gx, ok), _mm256_and_ps(gy, ok));
            let (ix, iy) = (_mm256_cvttps_epi32(gx), _mm256_cvttps_epi32(gy));
            let fx = _mm256_sub_ps(gx, _mm256_cvtepi32_ps(ix));
            let fy = _mm256_sub_ps(gy, _mm256_cvtepi32_ps(iy));
            let i = _mm256_add_epi32(_mm256_mullo_epi32(iy, width), ix);
            let mut at = [0i32; 8];
            // SAFETY: eight `i32`s into eight.
            unsafe { _mm256_storeu_si256(at.as_mut_ptr().cast(), i) };
            for (half, doubled) in doubled.iter().enumerate() {
                let k = 4 * half;
                let lanes = [at[k], at[k + 1], at[k + 2], at[k + 3]];
                let pairs = [fx, fy, ok].map(|v| _mm256_permutevar8x32_ps(v, *doubled));
                // SAFETY: `lanes` as `interpolate_four` needs it (`ix + 1 < nx`,
                // `iy + 1 < ny` checked above for the lanes on the table, 0 for the
                // others), and `col + k + 4 <= n`, within both rows.
                unsafe {
                    interpolate_four(
                        table,
                        lanes,
                        pairs,
                        us.as_mut_ptr().add(col + k),
                        vs.as_mut_ptr().add(col + k),
                    )
                };
            }
            col += 8;
        }
        n
    }

    /// Eight bilinear samples at a time with AVX2 gathers: one 32-bit gather fetches
    /// two horizontally adjacent 16-bit pixels. Returns how many leading columns it did
    /// (a multiple of 8); the caller does the rest.
    ///
    /// # Safety
    /// The processor must support AVX2 and FMA, and `src.len() == iw * ih` with
    /// `iw, ih >= 2` and `2 * iw * ih < i32::MAX`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gather_row_avx2(
        src: &[u16],
        iw: usize,
        ih: usize,
        us: &[f32],
        vs: &[f32],
        out: &mut [u16],
        ok: &mut [u8],
    ) -> usize {
        let n = us.len() / 8 * 8;
        let zero = _mm256_setzero_ps();
        let half = _mm256_set1_ps(0.5);
        let umax = _mm256_set1_ps((iw - 1) as f32);
        let vmax = _mm256_set1_ps((ih - 1) as f32);
        let umax_i = _mm256_set1_epi32(iw as i32 - 2);
        let vmax_i = _mm256_set1_epi32(ih as i32 - 2);
        let stride = _mm256_set1_epi32(iw as i32);
        let low16 = _mm256_set1_epi32(0xffff);
        let row0 = src.as_ptr() as *const i32;
        // SAFETY: iw < src.len(), so the pointer stays inside the slice.
        let row1 = unsafe { src.as_ptr().add(iw) } as *const i32;
        let mut col = 0;
        while col < n {
            // SAFETY: col + 8 <= n <= the slices' lengths.
            let u = unsafe { _mm256_loadu_ps(us.as_ptr().add(col)) };
            // SAFETY: as for `u`.
            let v = unsafe { _mm256_loadu_ps(vs.as_ptr().add(col)) };
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(u, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(v, zero),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LE_OQ>(u, umax),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(v, vmax),
                ),
            );
            let mask = _mm256_movemask_ps(inside);
            if mask != 0 {
                let uc = _mm256_and_ps(u, inside);
                let vc = _mm256_and_ps(v, inside);
                let u0 = _mm256_min_epi32(_mm256_cvttps_epi32(uc), umax_i);
                let v0 = _mm256_min_epi32(_mm256_cvttps_epi32(vc), vmax_i);
                let fu = _mm256_sub_ps(uc, _mm256_cvtepi32_ps(u0));
                let fv = _mm256_sub_ps(vc, _mm256_cvtepi32_ps(v0));
                let idx = _mm256_add_epi32(_mm256_mullo_epi32(v0, stride), u0);
                // SAFETY: 0 <= u0 <= iw-2 and 0 <= v0 <= ih-2, so the 4 bytes at pixel
                // idx (pixels idx, idx+1) and at idx+iw (idx+iw, idx+iw+1) lie in src.
                // Scalar loads beat the gather instruction on processors where it is
                // microcoded, and cost little elsewhere.
                let mut lanes = [0i32; 8];
                // SAFETY: lanes holds exactly eight i32.
                unsafe { _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, idx) };
                let pair = |base: *const i32, k: usize| {
                    // SAFETY: as above, every lane's index is a valid pair offset.
                    unsafe {
                        (base as *const u8)
                            .add(2 * lanes[k] as usize)
                            .cast::<i32>()
                            .read_unaligned()
                    }
                };
                let top_pair = _mm256_setr_epi32(
                    pair(row0, 0),
                    pair(row0, 1),
                    pair(row0, 2),
                    pair(row0, 3),
                    pair(row0, 4),
                    pair(row0, 5),
                    pair(row0, 6),
                    pair(row0, 7),
                );
                let bottom_pair = _mm256_setr_epi32(
                    pair(row1, 0),
                    pair(row1, 1),
                    pair(row1, 2),
                    pair(row1, 3),
                    pair(row1, 4),
                    pair(row1, 5),
                    pair(row1, 6),
                    pair(row1, 7),
                );
                let a = _mm256_cvtepi32_ps(_mm256_and_si256(top_pair, low16));
                let b = _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(top_pair));
                let c = _mm256_cvtepi32_ps(_mm256_and_si256(bottom_pair, low16));
                let d = _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(bottom_pair));
                let top = _mm256_fmadd_ps(_mm256_sub_ps(b, a), fu, a);
                let bottom = _mm256_fmadd_ps(_mm256_sub_ps(d, c), fu, c);
                let value = _mm256_fmadd_ps(_mm256_sub_ps(bottom, top), fv, top);
                // Eight samples (each below 65 536) as u16, in order; blended into
                // the outputs where inside.
                let samples = _mm256_cvttps_epi32(_mm256_add_ps(value, half));
                let packed = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(
                    samples, samples,
                ));
                let inside16 = _mm256_castsi256_si128(_mm256_permute4x64_epi64::<0b11_01_10_00>(
                    _mm256_packs_epi32(_mm256_castps_si256(inside), _mm256_castps_si256(inside)),
                ));
                let inside8 = _mm_packs_epi16(inside16, inside16);
                // SAFETY: col + 8 <= n <= the lengths of out and ok.
                unsafe {
                    let out_ptr = out.as_mut_ptr().add(col) as *mut __m128i;
                    let old = _mm_loadu_si128(out_ptr);
                    _mm_storeu_si128(
                        out_ptr,
                        _mm_blendv_epi8(old, _mm256_castsi256_si128(packed), inside16),
                    );
                    let ok_ptr = ok.as_mut_ptr().add(col) as *mut i64;
                    let old_ok = _mm_loadl_epi64(ok_ptr as *const __m128i);
                    let new_ok = _mm_blendv_epi8(old_ok, _mm_set1_epi8(1), inside8);
                    _mm_storel_epi64(ok_ptr as *mut __m128i, new_ok);
                }
            }
            col += 8;
        }
        n
    }

    /// [`crate::preprocess::warp::project_pinhole_points`] compiled for AVX-512: the same
    /// operations, sixteen lanes.
    ///
    /// # Safety
    /// The processor must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn project_pinhole_points_avx512(
        d: &crate::preprocess::warp::PinholeDirect,
        xs: &[f64],
        ys: &[f64],
        us: &mut [f32],
        vs: &mut [f32],
    ) {
        crate::preprocess::warp::project_pinhole_points(d, xs, ys, us, vs)
    }

    #[target_feature(enable = "avx512f")]
    /// Sixteen lanes and twice the registers where the processor has AVX-512.
    ///
    /// # Safety
    /// The processor must support AVX-512F.
    pub unsafe fn project_pinhole_avx512(
        d: &crate::preprocess::warp::PinholeDirect,
        start: [f64; 2],
        step: [f64; 2],
        us: &mut [f32],
        vs: &mut [f32],
    ) {
        crate::preprocess::warp::project_pinhole(d, start, step, us, vs)
    }

    /// [`crate::preprocess::warp::project_pinhole`] eight columns at a time, written out: the
    /// same multiplies and adds in the same order (none fused), so the same bits. Left
    /// to the compiler, the loop kept its constants on the stack and stored through
    /// masks, at a quarter of the mosaic build's time.
    ///
    /// # Safety
    /// The processor must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn project_pinhole_avx2(
        d: &crate::preprocess::warp::PinholeDirect,
        start: [f64; 2],
        step: [f64; 2],
        us: &mut [f32],
        vs: &mut [f32],
    ) {
        use crate::preprocess::warp::{PinholeRow, pinhole_at};
        let row = PinholeRow::new(start, step);
        let n = us.len().min(vs.len());
        let (x0, y0) = (_mm256_set1_ps(row.x0), _mm256_set1_ps(row.y0));
        let (dx, dy) = (_mm256_set1_ps(row.dx), _mm256_set1_ps(row.dy));
        let [k1, k2, p1, p2, k3] = d.k;
        let (k1, k2, k3) = (_mm256_set1_ps(k1), _mm256_set1_ps(k2), _mm256_set1_ps(k3));
        let (two_p1, two_p2) = (_mm256_set1_ps(2.0 * p1), _mm256_set1_ps(2.0 * p2));
        let (p1, p2) = (_mm256_set1_ps(p1), _mm256_set1_ps(p2));
        let (one, two, inv_h) = (
            _mm256_set1_ps(1.0),
            _mm256_set1_ps(2.0),
            _mm256_set1_ps(d.inv_h),
        );
        let (fx, fy) = (_mm256_set1_ps(d.fx), _mm256_set1_ps(d.fy));
        let (cx, cy) = (_mm256_set1_ps(d.cx), _mm256_set1_ps(d.cy));
        let r2_max = _mm256_set1_ps(d.r2_max);
        let [c0, c1, c2, c3] = d.crop;
        let (cx0, cy0) = (_mm256_set1_ps(c0), _mm256_set1_ps(c1));
        let (cx1, cy1) = (_mm256_set1_ps(c2), _mm256_set1_ps(c3));
        let nan = _mm256_set1_ps(f32::NAN);
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut col = 0;
        while col + 8 <= n {
            let c = _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_set1_epi32(col as i32), lanes));
            let x = _mm256_add_ps(x0, _mm256_mul_ps(c, dx));
            let y = _mm256_add_ps(y0, _mm256_mul_ps(c, dy));
            let xn = _mm256_mul_ps(x, inv_h);
            let yn = _mm256_mul_ps(y, inv_h);
            let r2 = _mm256_add_ps(_mm256_mul_ps(xn, xn), _mm256_mul_ps(yn, yn));
            // 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            let radial = _mm256_add_ps(
                one,
                _mm256_mul_ps(
                    r2,
                    _mm256_add_ps(
                        k1,
                        _mm256_mul_ps(r2, _mm256_add_ps(k2, _mm256_mul_ps(r2, k3))),
                    ),
                ),
            );
            // xn * radial + 2 p1 xn yn + p2 (r2 + 2 xn xn)
            let xd = _mm256_add_ps(
                _mm256_add_ps(
                    _mm256_mul_ps(xn, radial),
                    _mm256_mul_ps(_mm256_mul_ps(two_p1, xn), yn),
                ),
                _mm256_mul_ps(
                    p2,
                    _mm256_add_ps(r2, _mm256_mul_ps(_mm256_mul_ps(two, xn), xn)),
                ),
            );
            // yn * radial + p1 (r2 + 2 yn yn) + 2 p2 xn yn
            let yd = _mm256_add_ps(
                _mm256_add_ps(
                    _mm256_mul_ps(yn, radial),
                    _mm256_mul_ps(
                        p1,
                        _mm256_add_ps(r2, _mm256_mul_ps(_mm256_mul_ps(two, yn), yn)),
                    ),
                ),
                _mm256_mul_ps(_mm256_mul_ps(two_p2, xn), yn),
            );
            let ok = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LE_OQ>(r2, r2_max),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(x, cx0),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(x, cx1),
                    ),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(y, cy0),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(y, cy1),
                ),
            );
            let u = _mm256_blendv_ps(nan, _mm256_add_ps(_mm256_mul_ps(fx, xd), cx), ok);
            let v = _mm256_blendv_ps(nan, _mm256_add_ps(_mm256_mul_ps(fy, yd), cy), ok);
            // SAFETY: col + 8 <= n <= the lengths of us and vs.
            unsafe {
                _mm256_storeu_ps(us.as_mut_ptr().add(col), u);
                _mm256_storeu_ps(vs.as_mut_ptr().add(col), v);
            }
            col += 8;
        }
        for (k, (u, v)) in us.iter_mut().zip(vs.iter_mut()).enumerate().skip(col) {
            [*u, *v] = pinhole_at(d, &row, k);
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::skip;
    use super::x86;
    use crate::cpu::Features;
    use crate::preprocess::warp::{ProjectionTable, gather_row_scalar};

    /// A 640×480 pinhole camera with strong radial and tangential distortion.
    fn distorted_camera() -> crate::camera::Camera {
        crate::camera::Camera {
            id: "c".into(),
            intrinsics: crate::camera::Intrinsics::new(
                640,
                480,
                420.0,
                415.0,
                322.5,
                241.0,
                crate::camera::Lens::Pinhole([-0.28, 0.09, 0.0015, -0.0011, -0.012]),
            ),
            vehicle_from_camera: crate::Pose2::IDENTITY,
            ceiling_distance_m: 2.2,
        }
    }

    /// A 640×480 fisheye camera, looked up in a table.
    fn fisheye_camera() -> crate::camera::Camera {
        crate::camera::Camera {
            intrinsics: crate::camera::Intrinsics::new(
                640,
                480,
                230.0,
                228.0,
                321.0,
                239.5,
                crate::camera::Lens::Fisheye([0.04, -0.012, 0.003, -0.0008]),
            ),
            ..distorted_camera()
        }
    }

    #[test]
    fn the_avx2_table_lookup_gives_the_scalar_bits() {
        if !Features::detected().avx2 {
            return skip("lookup_row_avx2");
        }
        let camera = fisheye_camera();
        let whole = ProjectionTable::new(&camera, 0.04);
        assert!(whole.direct.is_none(), "a fisheye lens is looked up");
        let cropped = whole.cropped(2.0, 1.5);
        let within = whole.within_stretch(&camera, 3.0);
        let mut compared = 0usize;
        for table in [&whole, &cropped, &within] {
            for (row, n) in (0..80).zip([517usize, 8, 7, 640, 1, 3].into_iter().cycle()) {
                // From off the table on the left to off it on the right, and a row
                // through a NaN start.
                let start = [
                    whole.footprint_in_camera[0] - 0.3,
                    whole.footprint_in_camera[1] - 0.2 + row as f64 * 0.09,
                ];
                let start = if row == 13 { [f64::NAN, 0.0] } else { start };
                let step = [0.0171, 0.0013];
                let (mut us, mut vs) = (vec![0f32; n], vec![0f32; n]);
                let nodes = table.table_row(start, step);
                // SAFETY: AVX2 was detected above.
                let done = unsafe { x86::lookup_row_avx2(table, &nodes, &mut us, &mut vs) };
                assert_eq!(done, n / 8 * 8);
                for col in 0..done {
                    let [su, sv] = table.lookup_node(&nodes, col);
                    assert_eq!(us[col].to_bits(), su.to_bits(), "row {row} col {col}: u");
                    assert_eq!(vs[col].to_bits(), sv.to_bits(), "row {row} col {col}: v");
                    compared += usize::from(su.is_finite());
                }
            }
        }
        assert!(compared > 5_000, "{compared} projected points");
    }

    #[test]
    fn the_avx2_table_lookup_of_points_gives_the_scalar_bits() {
        if !Features::detected().avx2 {
            return skip("lookup_points_avx2");
        }
        let camera = fisheye_camera();
        let whole = ProjectionTable::new(&camera, 0.04);
        let [x0, y0, x1, y1] = whole.footprint_in_camera;
        let mut compared = 0usize;
        for table in [
            &whole,
            &whole.cropped(2.0, 1.5),
            &whole.within_stretch(&camera, 3.0),
        ] {
            // Points of a back that rises and falls, from off the table to off it, a
            // NaN among them; lengths that leave a tail.
            for n in [1003usize, 8, 3] {
                let xs: Vec<f64> = (0..n)
                    .map(|i| {
                        let t = i as f64 / n as f64;
                        let x = (x0 - 0.3 + t * (x1 - x0 + 0.6)) * (1.0 + 0.04 * (t * 50.0).sin());
                        if i == 5 { f64::NAN } else { x }
                    })
                    .collect();
                let ys: Vec<f64> = (0..n)
                    .map(|i| y0 - 0.2 + (i * 37 % n) as f64 / n as f64 * (y1 - y0 + 0.4))
                    .collect();
                let (mut us, mut vs) = (vec![0f32; n], vec![0f32; n]);
                // SAFETY: AVX2 was detected above.
                let done = unsafe { x86::lookup_points_avx2(table, &xs, &ys, &mut us, &mut vs) };
                assert_eq!(done, n / 4 * 4);
                for i in 0..done {
                    let [su, sv] = table.lookup(xs[i], ys[i]);
                    assert_eq!(us[i].to_bits(), su.to_bits(), "point {i}: u");
                    assert_eq!(vs[i].to_bits(), sv.to_bits(), "point {i}: v");
                    compared += usize::from(su.is_finite());
                }
            }
        }
        assert!(compared > 500, "{compared} projected points");
    }

    #[test]
    fn the_avx2_pinhole_projection_gives_the_scalar_bits() {
        if !Features::detected().avx2_fma() {
            return skip("project_pinhole_avx2");
        }
        let camera = distorted_camera();
        let whole = ProjectionTable::new(&camera, 0.04);
        let cropped = whole.cropped(2.0, 1.5);
        let mut compared = 0usize;
        for table in [&whole, &cropped] {
            let Some(d) = table.direct else {
                panic!("a pinhole lens projects in closed form");
            };
            for (row, n) in (0..60).zip([517usize, 8, 7, 640, 1].into_iter().cycle()) {
                let start = [
                    whole.footprint_in_camera[0] - 0.05,
                    whole.footprint_in_camera[1] + row as f64 * 0.05,
                ];
                let step = [0.0071, 0.0009];
                let (mut us, mut vs) = (vec![0f32; n], vec![0f32; n]);
                // SAFETY: AVX2 and FMA were detected above.
                unsafe { x86::project_pinhole_avx2(&d, start, step, &mut us, &mut vs) };
                let (mut su, mut sv) = (vec![0f32; n], vec![0f32; n]);
                crate::preprocess::warp::project_pinhole(&d, start, step, &mut su, &mut sv);
                for col in 0..n {
                    assert_eq!(
                        us[col].to_bits(),
                        su[col].to_bits(),
                        "row {row} col {col}: u"
                    );
                    assert_eq!(
                        vs[col].to_bits(),
                        sv[col].to_bits(),
                        "row {row} col {col}: v"
                    );
                    compared += usize::from(su[col].is_finite());
                }
            }
        }
        assert!(compared > 5_000, "{compared} projected points");
    }

    #[test]
    fn the_vector_pinhole_points_give_the_scalar_bits() {
        let camera = distorted_camera();
        let table = ProjectionTable::new(&camera, 0.04).cropped(2.0, 1.5);
        let Some(d) = table.direct else {
            panic!("a pinhole lens projects in closed form");
        };
        // Points of a back that rises and falls: not a row, each its own scale; some
        // outside the crop and the lens, one NaN, a negative zero.
        let n = 1001;
        let [x0, y0, x1, y1] = table.footprint_in_camera;
        let xs: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / n as f64;
                match i {
                    7 => f64::NAN,
                    8 => -0.0,
                    _ => (x0 - 0.3 + t * (x1 - x0 + 0.6)) * (1.0 + 0.05 * (t * 40.0).sin()),
                }
            })
            .collect();
        let ys: Vec<f64> = (0..n)
            .map(|i| y0 - 0.2 + (i * 37 % n) as f64 / n as f64 * (y1 - y0 + 0.4))
            .collect();
        let (mut us, mut vs) = (vec![0f32; n], vec![0f32; n]);
        super::project_pinhole_points(&d, &xs, &ys, &mut us, &mut vs);
        let (mut su, mut sv) = (vec![0f32; n], vec![0f32; n]);
        crate::preprocess::warp::project_pinhole_points(&d, &xs, &ys, &mut su, &mut sv);
        let mut finite = 0;
        for i in 0..n {
            assert_eq!(us[i].to_bits(), su[i].to_bits(), "point {i}: u");
            assert_eq!(vs[i].to_bits(), sv[i].to_bits(), "point {i}: v");
            finite += usize::from(su[i].is_finite());
        }
        assert!(finite > 500 && finite < n, "{finite} of {n} points imaged");
        #[cfg(target_arch = "x86_64")]
        if Features::detected().avx512f {
            // SAFETY: AVX-512F was detected just above.
            unsafe { x86::project_pinhole_points_avx512(&d, &xs, &ys, &mut us, &mut vs) };
            for i in 0..n {
                assert_eq!(us[i].to_bits(), su[i].to_bits(), "point {i}: u (AVX-512)");
                assert_eq!(vs[i].to_bits(), sv[i].to_bits(), "point {i}: v (AVX-512)");
            }
        }
    }

    #[test]
    fn the_avx2_gather_differs_from_the_scalar_samples_by_at_most_one_step() {
        if !Features::detected().avx2_fma() {
            return skip("gather_row_avx2");
        }
        let camera = distorted_camera();
        let (iw, ih) = (640usize, 480usize);
        let mut rng = crate::rng::Rng::new(17);
        let src: Vec<u16> = (0..iw * ih)
            .map(|_| (rng.next_u64() % 65_536) as u16)
            .collect();
        let table = ProjectionTable::new(&camera, 0.04);
        let (mut compared, mut differ, mut worst) = (0usize, 0usize, 0i32);
        for row in 0..120 {
            let start = [
                table.footprint_in_camera[0] - 0.05,
                table.footprint_in_camera[1] + row as f64 * 0.013,
            ];
            let step = [0.0071, 0.0009];
            let n = 517;
            let (mut us, mut vs) = (vec![0f32; n], vec![0f32; n]);
            table.project_row(start, step, &mut us, &mut vs);
            let (mut fast, mut fast_ok) = (vec![7u16; n], vec![0u8; n]);
            // SAFETY: AVX2 and FMA were detected above; the image is exactly iw × ih.
            let done =
                unsafe { x86::gather_row_avx2(&src, iw, ih, &us, &vs, &mut fast, &mut fast_ok) };
            assert_eq!(done, n / 8 * 8);
            // The scalar samples of the same columns: the tail loop over all of them.
            let (mut slow, mut slow_ok) = (vec![7u16; n], vec![0u8; n]);
            gather_row_scalar(&src, iw, ih, &us, &vs, &mut slow, &mut slow_ok, 0);
            for col in 0..done {
                assert_eq!(fast_ok[col], slow_ok[col], "row {row} col {col}: validity");
                let d = (fast[col] as i32 - slow[col] as i32).abs();
                if slow_ok[col] == 1 {
                    compared += 1;
                    differ += (d > 0) as usize;
                    worst = worst.max(d);
                } else {
                    assert_eq!(fast[col], 7, "untouched outside the image");
                }
            }
        }
        assert!(compared > 30_000, "{compared}");
        assert!(worst <= 1, "worst difference {worst} steps of 1/256");
        eprintln!("gather: {differ} of {compared} samples differ by one step of 1/256");
    }
}
