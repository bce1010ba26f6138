//! Candidate scores (spec §4.4): the `W`-weighted mean absolute difference
//! (`paper_sad`, the baseline) and `1 - ZNCC`, over pixels valid in both the query and
//! the mosaic, with the overlap fraction the minimum-overlap rule needs. The row
//! kernels are branch-free; `paper_sad` has an AVX2 path, tested equal to the scalar one.

use super::MosaicView;
use crate::grid::PixelRect;
use crate::preprocess::PreparedFrame;

pub use crate::params::ScoreKind;

/// Row padding of a [`Patch`]: the AVX2 kernel takes 16 pixels at a time.
const LANES: usize = 16;

/// A query patch ready for scoring: rows padded with invalid pixels to a multiple of
/// [`LANES`], and its count of valid pixels (the overlap's denominator).
#[derive(Clone, Debug)]
pub(super) struct Patch {
    pub frame: PreparedFrame,
    pub valid_count: u64,
}

impl Patch {
    pub fn new(frame: PreparedFrame) -> Patch {
        let valid_count = frame.valid.iter().filter(|&&v| v != 0).count() as u64;
        let (w, h) = (frame.rect.width as usize, frame.rect.height as usize);
        let padded = w.div_ceil(LANES) * LANES;
        if padded == w || frame.value.len() != w * h || frame.valid.len() != w * h {
            return Patch { frame, valid_count };
        }
        let (mut value, mut valid) = (vec![0u8; padded * h], vec![0u8; padded * h]);
        for row in 0..h {
            value[row * padded..row * padded + w].copy_from_slice(&frame.value[row * w..][..w]);
            valid[row * padded..row * padded + w].copy_from_slice(&frame.valid[row * w..][..w]);
        }
        Patch {
            frame: PreparedFrame {
                rect: PixelRect {
                    width: padded as u32,
                    ..frame.rect
                },
                value,
                valid,
            },
            valid_count,
        }
    }
}

/// The score at one candidate shift (mosaic pixels) and the overlap fraction (query
/// pixels on valid mosaic pixels over all valid query pixels). `INFINITY` where no
/// weighted pixel overlaps.
pub(super) fn score_at(
    kind: ScoreKind,
    view: &MosaicView,
    query: &Patch,
    dx: i64,
    dy: i64,
) -> (f64, f64) {
    let (total, query) = (query.valid_count, &query.frame);
    let rect = query.rect;
    let (w, h) = (rect.width as usize, rect.height as usize);
    // Columns of the query that fall inside the view, the same for every row.
    let x_first = rect.c0 + dx - view.c0;
    let col_lo = (-x_first).clamp(0, w as i64) as usize;
    let col_hi = (view.width as i64 - x_first).clamp(0, w as i64) as usize;
    // Rows likewise.
    let y_first = rect.q0 + dy - view.q0;
    let row_lo = (-y_first).clamp(0, h as i64) as usize;
    let row_hi = (view.height as i64 - y_first).clamp(0, h as i64) as usize;
    let mut acc = Sums::default();
    let len = col_hi.saturating_sub(col_lo);
    let rows_fit = row_hi <= h
        && query.value.len() >= w * h
        && query.valid.len() >= w * h
        && (y_first + row_hi as i64) as usize <= view.height
        && view.m.len() >= view.width * view.height
        && view.v.len() >= view.width * view.height
        && view.wv.len() >= view.width * view.height;
    if len > 0 && row_lo < row_hi && rows_fit {
        let block = Block {
            q: &query.value,
            qv: &query.valid,
            q_stride: w,
            m: view.m,
            v: view.v,
            wv: view.wv,
            narrow: view.narrow,
            m_stride: view.width,
            rows: row_lo..row_hi,
            q_col: col_lo,
            m_col: (x_first + col_lo as i64) as usize,
            m_row: y_first,
            len,
        };
        match kind {
            ScoreKind::PaperSad => acc.add_sad_block(&block),
            ScoreKind::Zncc => {
                block.for_each_row(|q, qv, m, mv, wv| acc.add_zncc(q, qv, m, mv, wv))
            }
        }
    }
    let overlap = if total > 0 {
        acc.overlap as f64 / total as f64
    } else {
        0.0
    };
    if acc.sw == 0 {
        return (f64::INFINITY, overlap);
    }
    let n = acc.sw as f64;
    let score = match kind {
        ScoreKind::PaperSad => acc.sad as f64 / n,
        ScoreKind::Zncc => {
            let (mq, mm) = (acc.sq as f64 / n, acc.sm as f64 / n);
            let vq = acc.sqq as f64 / n - mq * mq;
            let vm = acc.smm as f64 / n - mm * mm;
            let cov = acc.sqm as f64 / n - mq * mm;
            if vq <= 1e-9 || vm <= 1e-9 {
                1.0
            } else {
                1.0 - cov / (vq * vm).sqrt()
            }
        }
    };
    (score, overlap)
}

/// The rectangle of query rows and columns that one candidate lays on the mosaic
/// (all of it inside both).
struct Block<'a> {
    q: &'a [u8],
    qv: &'a [u8],
    q_stride: usize,
    m: &'a [u8],
    v: &'a [u8],
    wv: &'a [u16],
    /// Every weight below 2^15 ([`MosaicView::narrow`]).
    narrow: bool,
    m_stride: usize,
    rows: std::ops::Range<usize>,
    /// First query column, and the mosaic column and row offset it lands on.
    q_col: usize,
    m_col: usize,
    m_row: i64,
    len: usize,
}

impl Block<'_> {
    /// Every row's `len` query and mosaic pixels lie within the slices (what the vector
    /// kernels read without bounds checks).
    fn fits(&self) -> bool {
        let need_q = (self.rows.end.saturating_sub(1)) * self.q_stride + self.q_col + self.len;
        let last_m_row = self.m_row + self.rows.end as i64 - 1;
        let first_m_row = self.m_row + self.rows.start as i64;
        let need_m = (last_m_row.max(0) as usize) * self.m_stride + self.m_col + self.len;
        !self.rows.is_empty()
            && first_m_row >= 0
            && need_q <= self.q.len().min(self.qv.len())
            && need_m <= self.m.len().min(self.v.len()).min(self.wv.len())
    }

    /// Each row's query values and validity, mosaic values, validity and weights.
    fn for_each_row(&self, mut f: impl FnMut(&[u8], &[u8], &[u8], &[u8], &[u16])) {
        for row in self.rows.clone() {
            let qi = row * self.q_stride + self.q_col;
            let mi = (self.m_row + row as i64) as usize * self.m_stride + self.m_col;
            let (Some(q), Some(qv), Some(m), Some(mv), Some(wv)) = (
                self.q.get(qi..qi + self.len),
                self.qv.get(qi..qi + self.len),
                self.m.get(mi..mi + self.len),
                self.v.get(mi..mi + self.len),
                self.wv.get(mi..mi + self.len),
            ) else {
                continue;
            };
            f(q, qv, m, mv, wv);
        }
    }
}

/// Running sums of a candidate's score over pixels valid in both the query and the
/// mosaic: the overlap count, the summed weight, SAD and the weighted moments for ZNCC.
#[derive(Default, Debug, PartialEq)]
struct Sums {
    overlap: u64,
    sw: u64,
    sad: u64,
    sq: u64,
    sm: u64,
    sqq: u64,
    smm: u64,
    sqm: u64,
}

impl Sums {
    /// A whole candidate: the AVX2 kernel keeps its sums in registers across rows.
    fn add_sad_block(&mut self, block: &Block) {
        if let Some((overlap, sw, sad)) = simd::sad_block(block) {
            let tail = block.len % 16;
            self.overlap += overlap;
            self.sw += sw;
            self.sad += sad;
            let done = block.len - tail;
            if tail > 0 {
                block.for_each_row(|q, qv, m, mv, wv| {
                    self.add_sad_scalar(
                        &q[done..],
                        &qv[done..],
                        &m[done..],
                        &mv[done..],
                        &wv[done..],
                    )
                });
            }
            return;
        }
        block.for_each_row(|q, qv, m, mv, wv| self.add_sad_scalar(q, qv, m, mv, wv));
    }

    /// One row: query values and validity (0/1), mosaic values, validity (0/1) and
    /// weights (`W` where valid, else 0).
    #[cfg(test)]
    fn add_sad(&mut self, q: &[u8], qv: &[u8], m: &[u8], mv: &[u8], wv: &[u16]) {
        let block = Block {
            q,
            qv,
            q_stride: q.len(),
            m,
            v: mv,
            wv,
            narrow: super::narrow(wv),
            m_stride: m.len(),
            rows: 0..1,
            q_col: 0,
            m_col: 0,
            m_row: 0,
            len: q
                .len()
                .min(qv.len())
                .min(m.len())
                .min(mv.len())
                .min(wv.len()),
        };
        self.add_sad_block(&block);
    }

    fn add_sad_scalar(&mut self, q: &[u8], qv: &[u8], m: &[u8], mv: &[u8], wv: &[u16]) {
        let (mut overlap, mut sw, mut sad) = (0u64, 0u64, 0u64);
        for ((((&q, &qv), &m), &mv), &wv) in q.iter().zip(qv).zip(m).zip(mv).zip(wv) {
            let weight = qv as u32 * wv as u32;
            overlap += (qv & mv) as u64;
            sw += weight as u64;
            sad += (weight * (q as i32 - m as i32).unsigned_abs()) as u64;
        }
        self.overlap += overlap;
        self.sw += sw;
        self.sad += sad;
    }

    fn add_zncc(&mut self, q: &[u8], qv: &[u8], m: &[u8], mv: &[u8], wv: &[u16]) {
        let (mut overlap, mut sw) = (0u64, 0u64);
        let (mut sq, mut sm, mut sqq, mut smm, mut sqm) = (0u64, 0u64, 0u64, 0u64, 0u64);
        for ((((&q, &qv), &m), &mv), &wv) in q.iter().zip(qv).zip(m).zip(mv).zip(wv) {
            let weight = qv as u64 * wv as u64;
            let (q, m) = (q as u64, m as u64);
            overlap += (qv & mv) as u64;
            sw += weight;
            sq += weight * q;
            sm += weight * m;
            sqq += weight * q * q;
            smm += weight * m * m;
            sqm += weight * q * m;
        }
        self.overlap += overlap;
        self.sw += sw;
        self.sq += sq;
        self.sm += sm;
        self.sqq += sqq;
        self.smm += smm;
        self.sqm += sqm;
    }
}

/// The `paper_sad` AVX2 kernel and its safe entry point (chosen at run time by
/// [`crate::cpu::features`]; `TIMTAM_SCALAR=1` forces the scalar sums).
#[allow(unsafe_code)]
mod simd {
    #[cfg(target_arch = "x86_64")]
    use std::arch::x86_64::*;

    /// The sums of the leading multiple of 16 columns of every row of `block` (see
    /// [`sad_block_avx2`]), or None where the processor lacks AVX2.
    pub fn sad_block(block: &super::Block) -> Option<(u64, u64, u64)> {
        #[cfg(target_arch = "x86_64")]
        {
            let f = crate::cpu::features();
            if f.avx512bw && block.narrow {
                // SAFETY: the processor has AVX-512BW (detected by `cpu::features`).
                return Some(unsafe { sad_block_narrow_avx512(block) });
            }
            if f.avx2 {
                // SAFETY: the processor has AVX2 (detected by `cpu::features`).
                return Some(unsafe { sad_block_avx2(block) });
            }
        }
        let _ = block;
        None
    }

    /// Where row `row` of block `b` starts in its query values and validity and its
    /// mosaic values, validity and weights.
    ///
    /// # Safety
    /// [`super::Block::fits`] must hold and `row` be one of `b.rows`: then each pointer
    /// and the `len` elements after it lie within its slice.
    #[cfg(target_arch = "x86_64")]
    #[inline]
    #[allow(clippy::type_complexity)]
    unsafe fn row_starts(
        b: &super::Block,
        row: usize,
    ) -> (*const u8, *const u8, *const u8, *const u8, *const u16) {
        let qi = row * b.q_stride + b.q_col;
        let mi = (b.m_row + row as i64) as usize * b.m_stride + b.m_col;
        // SAFETY: within the slices by the caller's contract.
        unsafe {
            (
                b.q.as_ptr().add(qi),
                b.qv.as_ptr().add(qi),
                b.m.as_ptr().add(mi),
                b.v.as_ptr().add(mi),
                b.wv.as_ptr().add(mi),
            )
        }
    }

    /// Horizontal sum of eight `u32` lanes.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn sum_u32(v: __m256i) -> u64 {
        let mut lanes = [0u32; 8];
        // SAFETY: lanes holds exactly eight u32.
        unsafe { _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, v) };
        lanes.iter().map(|&x| x as u64).sum()
    }

    /// `paper_sad` sums over the leading multiple of 16 columns of every row of a
    /// block: overlap count, summed weight and weighted SAD.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub unsafe fn sad_block_avx2(block: &super::Block) -> (u64, u64, u64) {
        let n = block.len / 16 * 16;
        let zero = _mm256_setzero_si256();
        let ones = _mm256_set1_epi16(1);
        let (mut sw, mut sad) = (0u64, 0u64);
        let mut ov = _mm_setzero_si128();
        let (mut acc_sad, mut acc_sw) = (zero, zero);
        // Each u32 lane of the SAD accumulator takes two products below 2^24 per step:
        // 64 steps stay below 2^32.
        let mut steps = 0;
        let b = block;
        if !b.fits() {
            return (0, 0, 0);
        }
        for row in b.rows.clone() {
            // SAFETY: the block fits (checked above); the loop reads at most len
            // elements from each row start.
            let (q, qv, m, mv, wv) = unsafe { row_starts(b, row) };
            let mut i = 0;
            while i < n {
                // SAFETY: i + 16 <= n <= len elements from each row start (see above).
                let (qb, qvb, mb, mvb, w16) = unsafe {
                    (
                        _mm_loadu_si128(q.add(i) as *const __m128i),
                        _mm_loadu_si128(qv.add(i) as *const __m128i),
                        _mm_loadu_si128(m.add(i) as *const __m128i),
                        _mm_loadu_si128(mv.add(i) as *const __m128i),
                        _mm256_loadu_si256(wv.add(i) as *const __m256i),
                    )
                };
                ov = _mm_add_epi64(
                    ov,
                    _mm_sad_epu8(_mm_and_si128(qvb, mvb), _mm_setzero_si128()),
                );
                let diff =
                    _mm256_cvtepu8_epi16(_mm_sub_epi8(_mm_max_epu8(qb, mb), _mm_min_epu8(qb, mb)));
                let query_mask = _mm256_sub_epi16(zero, _mm256_cvtepu8_epi16(qvb));
                let weight = _mm256_and_si256(w16, query_mask);
                if b.narrow {
                    // Weights below 2^15 and differences below 2^8 are the same as
                    // signed 16-bit numbers: each pair's products summed in one step
                    // (below 2^24, as the wide sums' lanes).
                    acc_sad = _mm256_add_epi32(acc_sad, _mm256_madd_epi16(weight, diff));
                    acc_sw = _mm256_add_epi32(acc_sw, _mm256_madd_epi16(weight, ones));
                } else {
                    let lo = _mm256_mullo_epi16(weight, diff);
                    let hi = _mm256_mulhi_epu16(weight, diff);
                    acc_sad = _mm256_add_epi32(acc_sad, _mm256_unpacklo_epi16(lo, hi));
                    acc_sad = _mm256_add_epi32(acc_sad, _mm256_unpackhi_epi16(lo, hi));
                    acc_sw = _mm256_add_epi32(acc_sw, _mm256_unpacklo_epi16(weight, zero));
                    acc_sw = _mm256_add_epi32(acc_sw, _mm256_unpackhi_epi16(weight, zero));
                }
                i += 16;
                steps += 1;
                if steps == 64 {
                    sad += sum_u32(acc_sad);
                    sw += sum_u32(acc_sw);
                    (acc_sad, acc_sw, steps) = (zero, zero, 0);
                }
            }
        }
        sad += sum_u32(acc_sad);
        sw += sum_u32(acc_sw);
        let mut pair = [0u64; 2];
        // SAFETY: pair holds exactly two u64.
        unsafe { _mm_storeu_si128(pair.as_mut_ptr() as *mut __m128i, ov) };
        (pair[0] + pair[1], sw, sad)
    }

    /// Sum of sixteen non-negative `i32` lanes, without overflow.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn sum_i32x16(v: __m512i) -> u64 {
        let mut lanes = [0u32; 16];
        // SAFETY: lanes holds exactly sixteen u32.
        unsafe { _mm512_storeu_si512(lanes.as_mut_ptr().cast(), v) };
        lanes.iter().map(|&x| x as u64).sum()
    }

    /// [`sad_block_avx2`] for a block whose weights are all below 2^15
    /// ([`super::Block::narrow`]), 32 columns a step (the leading multiple of 16 of
    /// each row, as the AVX2 kernel, the last 16 of them where 32 do not fit): the same
    /// sums.
    ///
    /// # Safety
    /// The processor must support AVX-512BW and AVX-512VL.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512bw,avx512vl")]
    pub unsafe fn sad_block_narrow_avx512(block: &super::Block) -> (u64, u64, u64) {
        let n = block.len / 16 * 16;
        let b = block;
        if !b.fits() {
            return (0, 0, 0);
        }
        let ones = _mm512_set1_epi16(1);
        let (mut acc_sad, mut acc_sw) = (_mm512_setzero_si512(), _mm512_setzero_si512());
        let mut ov = _mm256_setzero_si256();
        let (mut sw, mut sad) = (0u64, 0u64);
        // Each i32 lane takes one pair's products (below 2^24) a step: 64 steps stay
        // below 2^31.
        let mut steps = 0;
        for row in b.rows.clone() {
            // SAFETY: the block fits (checked above); the loop reads at most n <= len
            // elements from each row start.
            let (q, qv, m, mv, wv) = unsafe { row_starts(b, row) };
            let mut i = 0;
            while i < n {
                // 32 columns, or the last 16 (the lanes above them masked off).
                let k: __mmask32 = if i + 32 <= n { u32::MAX } else { 0xFFFF };
                // SAFETY: the masked loads read only columns below n (see above).
                let (qb, qvb, mb, mvb, w) = unsafe {
                    (
                        _mm256_maskz_loadu_epi8(k, q.add(i).cast()),
                        _mm256_maskz_loadu_epi8(k, qv.add(i).cast()),
                        _mm256_maskz_loadu_epi8(k, m.add(i).cast()),
                        _mm256_maskz_loadu_epi8(k, mv.add(i).cast()),
                        _mm512_maskz_loadu_epi16(k, wv.add(i).cast()),
                    )
                };
                ov = _mm256_add_epi64(
                    ov,
                    _mm256_sad_epu8(_mm256_and_si256(qvb, mvb), _mm256_setzero_si256()),
                );
                let diff = _mm512_cvtepu8_epi16(_mm256_sub_epi8(
                    _mm256_max_epu8(qb, mb),
                    _mm256_min_epu8(qb, mb),
                ));
                // The weights where the query is valid.
                let seen = _mm256_test_epi8_mask(qvb, qvb);
                let weight = _mm512_maskz_mov_epi16(seen, w);
                acc_sad = _mm512_add_epi32(acc_sad, _mm512_madd_epi16(weight, diff));
                acc_sw = _mm512_add_epi32(acc_sw, _mm512_madd_epi16(weight, ones));
                i += 32;
                steps += 1;
                if steps == 64 {
                    sad += sum_i32x16(acc_sad);
                    sw += sum_i32x16(acc_sw);
                    (acc_sad, acc_sw, steps) = (_mm512_setzero_si512(), _mm512_setzero_si512(), 0);
                }
            }
        }
        sad += sum_i32x16(acc_sad);
        sw += sum_i32x16(acc_sw);
        let mut lanes = [0u64; 4];
        // SAFETY: lanes holds exactly four u64.
        unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast(), ov) };
        (lanes.iter().sum(), sw, sad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Query values and validity, mosaic values, validity and weights of one row.
    type Row = (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>, Vec<u16>);

    fn row(rng: &mut Rng, n: usize, max_w: u16) -> Row {
        let q: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 256) as u8).collect();
        let qv: Vec<u8> = (0..n)
            .map(|_| (!rng.next_u64().is_multiple_of(5)) as u8)
            .collect();
        let m: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 256) as u8).collect();
        let mv: Vec<u8> = (0..n)
            .map(|_| (!rng.next_u64().is_multiple_of(4)) as u8)
            .collect();
        let wv: Vec<u16> = mv
            .iter()
            .map(|&v| {
                if v != 0 {
                    (rng.next_u64() % (max_w as u64 + 1)) as u16
                } else {
                    0
                }
            })
            .collect();
        (q, qv, m, mv, wv)
    }

    #[test]
    fn simd_sad_equals_scalar_including_saturated_weights() {
        let mut rng = Rng::new(7);
        for (n, max_w) in [
            (0, 9),
            (15, 9),
            (16, 9),
            (37, 300),
            (4099, u16::MAX),
            (200, u16::MAX),
            // The largest weights the narrow (signed 16-bit) path takes, over more
            // than 64 steps of 32 columns, and a 16-column remainder.
            (4099, (1 << 15) - 1),
            (2096, (1 << 15) - 1),
            (48, 300),
        ] {
            let (q, qv, m, mv, mut wv) = row(&mut rng, n, max_w);
            if max_w == u16::MAX || max_w == (1 << 15) - 1 {
                // The worst case for the lane accumulators: every weight saturated.
                wv.iter_mut()
                    .zip(&mv)
                    .for_each(|(w, &v)| *w = max_w * v as u16);
            }
            let mut fast = Sums::default();
            fast.add_sad(&q, &qv, &m, &mv, &wv);
            let mut slow = Sums::default();
            slow.add_sad_scalar(&q, &qv, &m, &mv, &wv);
            assert_eq!(fast, slow, "{n} pixels, weights up to {max_w}");
            // The kernel itself, called directly (whatever `TIMTAM_SCALAR` says), on
            // the columns it covers.
            #[cfg(target_arch = "x86_64")]
            if crate::cpu::Features::detected().avx2 {
                // The wide path always, the narrow one where the weights allow it.
                for narrow in [false, max_w < 1 << 15] {
                    let block = Block {
                        q: &q,
                        qv: &qv,
                        q_stride: q.len(),
                        m: &m,
                        v: &mv,
                        wv: &wv,
                        narrow,
                        m_stride: m.len(),
                        rows: 0..1,
                        q_col: 0,
                        m_col: 0,
                        m_row: 0,
                        len: n,
                    };
                    // SAFETY: AVX2 was detected just above.
                    #[allow(unsafe_code)]
                    let (overlap, sw, sad) = unsafe { simd::sad_block_avx2(&block) };
                    let head = n / 16 * 16;
                    let mut slow = Sums::default();
                    slow.add_sad_scalar(
                        &q[..head],
                        &qv[..head],
                        &m[..head],
                        &mv[..head],
                        &wv[..head],
                    );
                    assert_eq!(
                        (overlap, sw, sad),
                        (slow.overlap, slow.sw, slow.sad),
                        "{n} pixels, narrow {narrow}"
                    );
                    if narrow && crate::cpu::Features::detected().avx512bw {
                        // SAFETY: AVX-512BW and VL were detected just above.
                        #[allow(unsafe_code)]
                        let wide = unsafe { simd::sad_block_narrow_avx512(&block) };
                        assert_eq!(wide, (overlap, sw, sad), "{n} pixels, AVX-512");
                    }
                }
            }
        }
    }

    #[test]
    fn padding_keeps_the_score() {
        let mut rng = Rng::new(3);
        let (w, h) = (23usize, 5usize);
        let value: Vec<u8> = (0..w * h).map(|_| (rng.next_u64() % 256) as u8).collect();
        let valid: Vec<u8> = (0..w * h)
            .map(|_| (!rng.next_u64().is_multiple_of(6)) as u8)
            .collect();
        let frame = PreparedFrame {
            rect: PixelRect {
                c0: 4,
                q0: 2,
                width: w as u32,
                height: h as u32,
            },
            value,
            valid,
        };
        let patch = Patch::new(frame.clone());
        assert_eq!(patch.frame.rect.width, 32);
        let (mw, mh) = (40usize, 20usize);
        let m: Vec<u8> = (0..mw * mh).map(|_| (rng.next_u64() % 256) as u8).collect();
        let v: Vec<u8> = (0..mw * mh)
            .map(|_| (!rng.next_u64().is_multiple_of(8)) as u8)
            .collect();
        let wv: Vec<u16> = v
            .iter()
            .map(|&v| v as u16 * (1 + (rng.next_u64() % 7) as u16))
            .collect();
        let view = MosaicView {
            resolution_m: 0.01,
            c0: 0,
            q0: 0,
            width: mw,
            height: mh,
            m: &m,
            v: &v,
            wv: &wv,
            narrow: true,
        };
        // The unpadded patch scored by brute force.
        let brute = |dx: i64, dy: i64| {
            let (mut sad, mut sw, mut overlap) = (0u64, 0u64, 0u64);
            for row in 0..h {
                for col in 0..w {
                    let (x, y) = (4 + col as i64 + dx, 2 + row as i64 + dy);
                    if x < 0 || y < 0 || x >= mw as i64 || y >= mh as i64 {
                        continue;
                    }
                    let (i, j) = (row * w + col, y as usize * mw + x as usize);
                    if frame.valid[i] == 0 || v[j] == 0 {
                        continue;
                    }
                    overlap += 1;
                    sw += wv[j] as u64;
                    sad += wv[j] as u64 * (frame.value[i] as i64 - m[j] as i64).unsigned_abs();
                }
            }
            let total = frame.valid.iter().filter(|&&v| v != 0).count() as f64;
            let score = if sw == 0 {
                f64::INFINITY
            } else {
                sad as f64 / sw as f64
            };
            (score, overlap as f64 / total)
        };
        for (dx, dy) in [
            (0, 0),
            (5, 3),
            (-6, -3),
            (14, 12),
            (30, 0),
            (-30, 0),
            (0, 25),
        ] {
            assert_eq!(
                score_at(ScoreKind::PaperSad, &view, &patch, dx, dy),
                brute(dx, dy),
                "shift {dx},{dy}"
            );
        }
    }
}
