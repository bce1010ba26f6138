//! One row of a query patch rotated from the base patch below full resolution
//! ([`super::query`]): bilinear samples of the base's values and validity, with the
//! scalar loop and an AVX2 one (eight pixels at a time, gathers for the four
//! neighbours) that does the same operations in the same order without fused
//! multiply-adds, so both give the same bytes (`TIMTAM_SCALAR=1` forces the scalar
//! loop; the test below compares them).
#![allow(unsafe_code)]

/// The base patch as sampled: values times validity and validity, `width × height`, with
/// a one-pixel invalid border so that every in-range sample has its four neighbours.
pub(super) struct Grid<'a> {
    pub width: usize,
    pub height: usize,
    pub sums: &'a [f32],
    pub weights: &'a [f32],
}

/// Where a row's pixels sample: at column `c` the camera axes `(x, y)` and the grid's
/// pixel coordinates `(u, v)` are `start + d_col * c` (in that order in both arrays),
/// and a pixel is inside where `crop` (`x0, y0, x1, y1`) holds `(x, y)`.
#[derive(Clone, Copy, Debug)]
pub(super) struct RowMap {
    pub start: [f32; 4],
    pub d_col: [f32; 4],
    pub crop: [f32; 4],
}

/// Fills `value` and `valid` (one row, the same length) from `grid` along `map`: the
/// weighted mean of the four neighbours where the pixel is inside and their weight is
/// at least a half, else 0 and invalid.
pub(super) fn rotate_row(grid: &Grid, map: &RowMap, value: &mut [u8], valid: &mut [u8]) {
    let n = value.len().min(valid.len());
    let (bw, bh) = (grid.width, grid.height);
    if bw < 2 || bh < 2 || grid.sums.len() < bw * bh || grid.weights.len() < bw * bh {
        value[..n].fill(0);
        valid[..n].fill(0);
        return;
    }
    let done = if crate::cpu::features().avx2 {
        rotate_row_detected(grid, map, &mut value[..n], &mut valid[..n])
    } else {
        0
    };
    rotate_row_scalar(grid, map, &mut value[..n], &mut valid[..n], done);
}

/// The scalar loop from column `from` on (`grid` checked by [`rotate_row`]).
fn rotate_row_scalar(grid: &Grid, map: &RowMap, value: &mut [u8], valid: &mut [u8], from: usize) {
    let bw = grid.width;
    let (u_max, v_max) = ((bw - 1) as f32, (grid.height - 1) as f32);
    let [x0, y0, x1, y1] = map.crop;
    let (start, d_col) = (map.start, map.d_col);
    let (sums, weights) = (grid.sums, grid.weights);
    for (col, (out, ok)) in value
        .iter_mut()
        .zip(valid.iter_mut())
        .enumerate()
        .skip(from)
    {
        let c = col as i32 as f32;
        let (x, y) = (start[0] + d_col[0] * c, start[1] + d_col[1] * c);
        let (u, v) = (start[2] + d_col[2] * c, start[3] + d_col[3] * c);
        let inside = x >= x0
            && x <= x1
            && y >= y0
            && y <= y1
            && u >= 0.0
            && v >= 0.0
            && u < u_max
            && v < v_max;
        // Outside, sample the (invalid) corner pixel and drop the result.
        let (u, v) = if inside { (u, v) } else { (0.0, 0.0) };
        let (u0, v0) = (u as usize, v as usize);
        let (fu, fv) = (u - u0 as f32, v - v0 as f32);
        let i = v0 * bw + u0;
        let (a, b, cc, d) = (
            (1.0 - fu) * (1.0 - fv),
            fu * (1.0 - fv),
            (1.0 - fu) * fv,
            fu * fv,
        );
        // u0 <= bw - 2 and v0 <= bh - 2 (u < u_max = bw - 1, likewise v), so the four
        // neighbours lie in `i..i + bw + 2`: one bounds check for all four.
        let (wq, sq) = (&weights[i..i + bw + 2], &sums[i..i + bw + 2]);
        let (weight, sum) = (
            a * wq[0] + b * wq[1] + cc * wq[bw] + d * wq[bw + 1],
            a * sq[0] + b * sq[1] + cc * sq[bw] + d * sq[bw + 1],
        );
        let good = inside && weight >= 0.5;
        *out = if good {
            (sum / weight + 0.5).min(255.0) as u8
        } else {
            0
        };
        *ok = good as u8;
    }
}

/// The vector part on whatever the processor has, whatever `TIMTAM_SCALAR` says: how
/// many columns it filled (a multiple of eight).
fn rotate_row_detected(grid: &Grid, map: &RowMap, value: &mut [u8], valid: &mut [u8]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::Features::detected().avx2 {
        // SAFETY: the processor has AVX2 (detected just above).
        return unsafe { x86::rotate_row_avx2(grid, map, value, valid) };
    }
    let _ = (grid, map, value, valid);
    0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Grid, RowMap};
    use std::arch::x86_64::*;

    /// # Safety
    /// The processor must have AVX2; `grid` as [`super::rotate_row`] checks it.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn rotate_row_avx2(
        grid: &Grid,
        map: &RowMap,
        value: &mut [u8],
        valid: &mut [u8],
    ) -> usize {
        let (bw, bh) = (grid.width, grid.height);
        // Every gathered index is at most `(bh - 2) bw + (bw - 2) + bw + 1 < bw bh`.
        if bw >= i32::MAX as usize / bh.max(1) {
            return 0;
        }
        let n = value.len().min(valid.len()) / 8 * 8;
        let s = |k: usize| _mm256_set1_ps(map.start[k]);
        let d = |k: usize| _mm256_set1_ps(map.d_col[k]);
        let (sx, sy, su, sv) = (s(0), s(1), s(2), s(3));
        let (dx, dy, du, dv) = (d(0), d(1), d(2), d(3));
        let [x0, y0, x1, y1] = map.crop.map(|c| _mm256_set1_ps(c));
        let zero = _mm256_setzero_ps();
        let one = _mm256_set1_ps(1.0);
        let (u_max, v_max) = (
            _mm256_set1_ps((bw - 1) as f32),
            _mm256_set1_ps((bh - 1) as f32),
        );
        let width = _mm256_set1_epi32(bw as i32);
        let step = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let (sums, weights) = (grid.sums.as_ptr(), grid.weights.as_ptr());
        let mut col = 0;
        while col < n {
            let c = _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_set1_epi32(col as i32), step));
            let x = _mm256_add_ps(sx, _mm256_mul_ps(dx, c));
            let y = _mm256_add_ps(sy, _mm256_mul_ps(dy, c));
            let u = _mm256_add_ps(su, _mm256_mul_ps(du, c));
            let v = _mm256_add_ps(sv, _mm256_mul_ps(dv, c));
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(x, x0),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(x, x1),
                    ),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(y, y0),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(y, y1),
                    ),
                ),
                _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(u, zero),
                        _mm256_cmp_ps::<_CMP_GE_OQ>(v, zero),
                    ),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_LT_OQ>(u, u_max),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(v, v_max),
                    ),
                ),
            );
            // Outside, the (invalid) corner pixel, as the scalar loop.
            let (u, v) = (_mm256_and_ps(u, inside), _mm256_and_ps(v, inside));
            let (iu, iv) = (_mm256_cvttps_epi32(u), _mm256_cvttps_epi32(v));
            let fu = _mm256_sub_ps(u, _mm256_cvtepi32_ps(iu));
            let fv = _mm256_sub_ps(v, _mm256_cvtepi32_ps(iv));
            let (gu, gv) = (_mm256_sub_ps(one, fu), _mm256_sub_ps(one, fv));
            let a = _mm256_mul_ps(gu, gv);
            let b = _mm256_mul_ps(fu, gv);
            let cc = _mm256_mul_ps(gu, fv);
            let dd = _mm256_mul_ps(fu, fv);
            let i = _mm256_add_epi32(_mm256_mullo_epi32(iv, width), iu);
            let i1 = _mm256_add_epi32(i, _mm256_set1_epi32(1));
            let ib = _mm256_add_epi32(i, width);
            let ib1 = _mm256_add_epi32(ib, _mm256_set1_epi32(1));
            // SAFETY: every index is within both grids (checked above and by
            // `rotate_row`; outside lanes read index 0's neighbours).
            let mix = |p: *const f32| unsafe {
                let q0 = _mm256_i32gather_ps::<4>(p, i);
                let q1 = _mm256_i32gather_ps::<4>(p, i1);
                let q2 = _mm256_i32gather_ps::<4>(p, ib);
                let q3 = _mm256_i32gather_ps::<4>(p, ib1);
                _mm256_add_ps(
                    _mm256_add_ps(
                        _mm256_add_ps(_mm256_mul_ps(a, q0), _mm256_mul_ps(b, q1)),
                        _mm256_mul_ps(cc, q2),
                    ),
                    _mm256_mul_ps(dd, q3),
                )
            };
            let (weight, sum) = (mix(weights), mix(sums));
            let good = _mm256_and_ps(
                inside,
                _mm256_cmp_ps::<_CMP_GE_OQ>(weight, _mm256_set1_ps(0.5)),
            );
            let mean = _mm256_min_ps(
                _mm256_add_ps(_mm256_div_ps(sum, weight), _mm256_set1_ps(0.5)),
                _mm256_set1_ps(255.0),
            );
            let bytes = _mm256_and_si256(_mm256_cvttps_epi32(mean), _mm256_castps_si256(good));
            let mut out = [0i32; 8];
            // SAFETY: eight lanes into eight `i32`s.
            unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), bytes) };
            let bits = _mm256_movemask_ps(good);
            for lane in 0..8 {
                value[col + lane] = out[lane] as u8;
                valid[col + lane] = ((bits >> lane) & 1) as u8;
            }
            col += 8;
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn the_vector_row_has_the_scalar_bytes() {
        let mut rng = Rng::new(11);
        let (w, h) = (53usize, 41usize);
        // A border of invalid padding, holes, and values of every grey.
        let mut sums = vec![0.0f32; w * h];
        let mut weights = vec![0.0f32; w * h];
        for row in 1..h - 1 {
            for col in 1..w - 1 {
                if rng.uniform() > 0.15 {
                    sums[row * w + col] = (rng.uniform() * 255.0).floor() as f32;
                    weights[row * w + col] = 1.0;
                }
            }
        }
        let grid = Grid {
            width: w,
            height: h,
            sums: &sums,
            weights: &weights,
        };
        let mut seen = 0;
        for trial in 0..200 {
            let turn = rng.range(-0.2, 0.2) as f32;
            let map = RowMap {
                start: [
                    rng.range(-1.0, 0.0) as f32,
                    rng.range(-0.6, 0.6) as f32,
                    rng.range(-3.0, 10.0) as f32,
                    rng.range(-3.0, h as f64 + 2.0) as f32,
                ],
                d_col: [0.01, 0.002 * turn, turn.cos(), turn.sin()],
                crop: [-0.9, -0.5, 0.5, 0.5],
            };
            let len = 37 + trial % 19;
            let (mut vector, mut vector_ok) = (vec![7u8; len], vec![7u8; len]);
            rotate_row(&grid, &map, &mut vector, &mut vector_ok);
            let (mut scalar, mut scalar_ok) = (vec![9u8; len], vec![9u8; len]);
            rotate_row_scalar(&grid, &map, &mut scalar, &mut scalar_ok, 0);
            assert_eq!(vector, scalar, "trial {trial}: values");
            assert_eq!(vector_ok, scalar_ok, "trial {trial}: validity");
            seen += scalar_ok.iter().filter(|&&ok| ok == 1).count();
        }
        assert!(
            seen > 1000,
            "only {seen} valid samples: the rows missed the grid"
        );
    }
}
