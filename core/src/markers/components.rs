//! The dark regions of a frame where tags may be: the frame at half resolution, 8-bit;
//! an adaptive threshold (the middle of the grey levels around each pixel) as a bit
//! mask; and its 4-connected components by runs, with their boxes, sizes, holes and
//! outlines.

use crate::imageio::GrayImage;

/// The frame at full or half resolution, 8-bit.
pub(super) struct Small {
    pub(super) w: usize,
    pub(super) h: usize,
    pixels: Vec<u8>,
}

impl Small {
    pub(super) fn new(image: &GrayImage, decimate: usize) -> Small {
        let (w, h) = (image.width as usize, image.height as usize);
        if decimate == 1 {
            return Small {
                w,
                h,
                pixels: image.data.iter().map(|&v| (v >> 8) as u8).collect(),
            };
        }
        let (sw, sh) = (w / 2, h / 2);
        let mut pixels = vec![0u8; sw * sh];
        for y in 0..sh {
            let r0 = &image.data[2 * y * w..2 * y * w + 2 * sw];
            let r1 = &image.data[(2 * y + 1) * w..(2 * y + 1) * w + 2 * sw];
            for ((out, a), b) in pixels[y * sw..(y + 1) * sw]
                .iter_mut()
                .zip(r0.chunks_exact(2))
                .zip(r1.chunks_exact(2))
            {
                let sum = a[0] as u32 + a[1] as u32 + b[0] as u32 + b[1] as u32;
                *out = (sum >> 10) as u8;
            }
        }
        Small {
            w: sw,
            h: sh,
            pixels,
        }
    }

    /// Dark pixels: below the middle of the grey levels around them (the minimum and
    /// maximum of `tile`-pixel tiles, widened by a tile each way), where those differ by
    /// at least `min_contrast`.
    pub(super) fn threshold(&self, tile: usize, min_contrast: f64) -> DarkMask {
        let (w, h) = (self.w, self.h);
        let (tw, th) = (w.div_ceil(tile), h.div_ceil(tile));
        let mut lo = vec![255u8; tw * th];
        let mut hi = vec![0u8; tw * th];
        // Down each band of tile rows element-wise (vectorised), then across each tile.
        let (mut col_lo, mut col_hi) = (vec![255u8; w], vec![0u8; w]);
        for ty in 0..th {
            col_lo.fill(255);
            col_hi.fill(0);
            for y in ty * tile..((ty + 1) * tile).min(h) {
                let row = &self.pixels[y * w..(y + 1) * w];
                for ((l, u), &v) in col_lo.iter_mut().zip(col_hi.iter_mut()).zip(row) {
                    *l = (*l).min(v);
                    *u = (*u).max(v);
                }
            }
            for (tx, (l, u)) in col_lo.chunks(tile).zip(col_hi.chunks(tile)).enumerate() {
                lo[ty * tw + tx] = l.iter().copied().min().unwrap_or(255);
                hi[ty * tw + tx] = u.iter().copied().max().unwrap_or(0);
            }
        }
        let lo3 = spread_3x3(&lo, tw, th, u8::min);
        let hi3 = spread_3x3(&hi, tw, th, u8::max);
        let min_contrast = min_contrast.clamp(0.0, 255.0) as u8;
        let threshold: Vec<u8> = lo3
            .iter()
            .zip(&hi3)
            .map(|(&a, &b)| {
                if b - a < min_contrast {
                    0
                } else {
                    a + (b - a) / 2
                }
            })
            .collect();
        let words = w.div_ceil(64);
        let mut dark = vec![0u64; words * h];
        // Each row of tiles' thresholds spread over the pixels once.
        let mut t_px = vec![0u8; w];
        for y in 0..h {
            if y % tile == 0 {
                let t_row = &threshold[(y / tile) * tw..(y / tile + 1) * tw];
                for (chunk, &t) in t_px.chunks_mut(tile).zip(t_row) {
                    chunk.fill(t);
                }
            }
            let row = &self.pixels[y * w..(y + 1) * w];
            let bits = &mut dark[y * words..(y + 1) * words];
            for ((word, pixels), thresholds) in
                bits.iter_mut().zip(row.chunks(64)).zip(t_px.chunks(64))
            {
                *word = match (
                    <&[u8; 64]>::try_from(pixels),
                    <&[u8; 64]>::try_from(thresholds),
                ) {
                    (Ok(pixels), Ok(thresholds)) => dark_bits(pixels, thresholds),
                    // The row's last, partial word: the bits past its end stay clear.
                    _ => {
                        let (mut p, mut t) = ([255u8; 64], [0u8; 64]);
                        p[..pixels.len()].copy_from_slice(pixels);
                        t[..thresholds.len()].copy_from_slice(thresholds);
                        dark_bits(&p, &t)
                    }
                };
            }
        }
        DarkMask { words, bits: dark }
    }
}

/// Each cell of a `tw` × `th` grid combined by `f` with its neighbours in a 3 × 3 block
/// (those inside the grid): across each row, then down, on whole rows at a time.
fn spread_3x3(grid: &[u8], tw: usize, th: usize, f: impl Fn(u8, u8) -> u8 + Copy) -> Vec<u8> {
    let mut across = grid.to_vec();
    for (out, row) in across.chunks_exact_mut(tw).zip(grid.chunks_exact(tw)) {
        for (o, &left) in out[1..].iter_mut().zip(row) {
            *o = f(*o, left);
        }
        for (o, &right) in out.iter_mut().zip(&row[1..]) {
            *o = f(*o, right);
        }
    }
    let mut both = across.clone();
    for (ty, out) in both.chunks_exact_mut(tw).enumerate() {
        for ny in [ty.saturating_sub(1), (ty + 1).min(th - 1)] {
            for (o, &v) in out.iter_mut().zip(&across[ny * tw..(ny + 1) * tw]) {
                *o = f(*o, v);
            }
        }
    }
    both
}

/// Bit `k` set where `pixels[k] < thresholds[k]`: on whole blocks of 64, which the
/// compiler turns into vector compares and mask moves.
#[inline]
pub(super) fn dark_bits(pixels: &[u8; 64], thresholds: &[u8; 64]) -> u64 {
    let mut below = [0u8; 64];
    for ((b, &v), &t) in below.iter_mut().zip(pixels).zip(thresholds) {
        *b = u8::from(v < t);
    }
    let mut acc = 0u64;
    for (k, chunk) in below.chunks_exact(8).enumerate() {
        // Eight 0/1 bytes gathered into the eight bits of one byte.
        let x = u64::from_le_bytes([
            chunk[0], chunk[1], chunk[2], chunk[3], chunk[4], chunk[5], chunk[6], chunk[7],
        ]);
        acc |= (x.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * k);
    }
    acc
}

/// Dark pixels as bits, 64 to a word, each row starting a new word.
pub(super) struct DarkMask {
    words: usize,
    bits: Vec<u64>,
}

/// A 4-connected component of dark pixels: its bounding box and size, and its holes.
pub(super) struct Component {
    pub(super) x0: usize,
    pub(super) x1: usize,
    pub(super) y0: usize,
    pub(super) y1: usize,
    pub(super) pixels: usize,
    /// Its runs, and the pairs of its runs in adjacent rows that touch: each hole
    /// closes one more loop, so the holes are `links + 1 - runs`.
    runs: usize,
    links: usize,
}

impl Component {
    /// Light regions it encloses (a tag's black ring encloses its white cells).
    pub(super) fn holes(&self) -> usize {
        (self.links + 1).saturating_sub(self.runs)
    }
}

struct Run {
    y: usize,
    x0: usize,
    x1: usize, // exclusive
}

/// The components of a frame, with the runs that make them.
pub(super) struct Labelled {
    pub(super) components: Vec<Component>,
    runs: Vec<Run>,
    component_of_run: Vec<usize>,
}

impl Labelled {
    /// The outlines of the components marked in `wanted`, gathered in one pass over the
    /// runs: at each pixel-edge line `y` the leftmost and rightmost corner of the rows
    /// above and below it, in order of `y` then `x` (what the hull needs, unsorted).
    pub(super) fn outlines(&self, wanted: &[bool]) -> Vec<Vec<[f64; 2]>> {
        let mut slot = vec![usize::MAX; self.components.len()];
        let mut spans: Vec<Vec<(usize, usize, usize)>> = Vec::new();
        for (c, &w) in wanted.iter().enumerate() {
            if w {
                slot[c] = spans.len();
                spans.push(Vec::new());
            }
        }
        // Each component's leftmost and rightmost dark pixel per row (runs come in row
        // order).
        for (run, &c) in self.runs.iter().zip(&self.component_of_run) {
            let k = slot[c];
            if k == usize::MAX {
                continue;
            }
            match spans[k].last_mut() {
                Some((y, x0, x1)) if *y == run.y => {
                    *x0 = (*x0).min(run.x0);
                    *x1 = (*x1).max(run.x1);
                }
                _ => spans[k].push((run.y, run.x0, run.x1)),
            }
        }
        spans
            .into_iter()
            .map(|rows| {
                let mut points = Vec::with_capacity(2 * rows.len() + 2);
                let mut above: Option<(usize, usize)> = None;
                for &(y, x0, x1) in &rows {
                    let (l, r) = match above {
                        Some((a0, a1)) => (x0.min(a0), x1.max(a1)),
                        None => (x0, x1),
                    };
                    points.push([l as f64, y as f64]);
                    points.push([r as f64, y as f64]);
                    above = Some((x0, x1));
                }
                if let (Some(&(y, _, _)), Some((a0, a1))) = (rows.last(), above) {
                    points.push([a0 as f64, (y + 1) as f64]);
                    points.push([a1 as f64, (y + 1) as f64]);
                }
                points
            })
            .collect()
    }
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Connected components by runs: each row's dark runs, joined with the overlapping runs
/// of the row above through union-find.
pub(super) fn components(dark: &DarkMask, w: usize, h: usize) -> Labelled {
    let mut runs: Vec<Run> = Vec::new();
    let mut row_start = Vec::with_capacity(h + 1);
    for y in 0..h {
        row_start.push(runs.len());
        // Runs from the bit transitions: bit p of `edges` is set where pixel p differs
        // from pixel p - 1; the bits past the row's end are clear.
        let mut carry = 0u64;
        let mut start = 0usize;
        for (i, &word) in dark.bits[y * dark.words..(y + 1) * dark.words]
            .iter()
            .enumerate()
        {
            let mut edges = word ^ ((word << 1) | carry);
            carry = word >> 63;
            while edges != 0 {
                let p = edges.trailing_zeros() as usize;
                let x = i * 64 + p;
                if (word >> p) & 1 == 1 {
                    start = x;
                } else {
                    runs.push(Run {
                        y,
                        x0: start,
                        x1: x,
                    });
                }
                edges &= edges - 1;
            }
        }
        if carry == 1 {
            runs.push(Run {
                y,
                x0: start,
                x1: w,
            });
        }
    }
    row_start.push(runs.len());
    let mut parent: Vec<usize> = (0..runs.len()).collect();
    let mut links = vec![0u32; runs.len()];
    for y in 1..h {
        let (mut a, a_end) = (row_start[y - 1], row_start[y]);
        let (mut b, b_end) = (row_start[y], row_start[y + 1]);
        while a < a_end && b < b_end {
            if runs[a].x0 < runs[b].x1 && runs[b].x0 < runs[a].x1 {
                links[b] += 1;
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                parent[ra.max(rb)] = ra.min(rb);
            }
            if runs[a].x1 <= runs[b].x1 {
                a += 1;
            } else {
                b += 1;
            }
        }
    }
    // Unions point the larger root at the smaller, and path halving keeps every
    // parent at or before its run: one forward pass labels each run from its parent.
    let mut components: Vec<Component> = Vec::new();
    let mut component_of_run: Vec<usize> = Vec::with_capacity(runs.len());
    for (i, run) in runs.iter().enumerate() {
        let c = match parent[i] {
            p if p == i => {
                components.push(Component {
                    x0: run.x0,
                    x1: run.x1 - 1,
                    y0: run.y,
                    y1: run.y,
                    pixels: 0,
                    runs: 0,
                    links: 0,
                });
                components.len() - 1
            }
            p => component_of_run[p],
        };
        component_of_run.push(c);
        let comp = &mut components[c];
        comp.x0 = comp.x0.min(run.x0);
        comp.x1 = comp.x1.max(run.x1 - 1);
        comp.y1 = comp.y1.max(run.y);
        comp.pixels += run.x1 - run.x0;
        comp.runs += 1;
        comp.links += links[i] as usize;
    }
    Labelled {
        components,
        runs,
        component_of_run,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The mask of a picture drawn with `#` for dark pixels.
    fn mask(rows: &[&str]) -> (DarkMask, usize, usize) {
        let (w, h) = (rows[0].len(), rows.len());
        let words = w.div_ceil(64);
        let mut bits = vec![0u64; words * h];
        for (y, row) in rows.iter().enumerate() {
            for (x, c) in row.bytes().enumerate() {
                if c == b'#' {
                    bits[y * words + x / 64] |= 1 << (x % 64);
                }
            }
        }
        (DarkMask { words, bits }, w, h)
    }

    #[test]
    fn components_count_their_pixels_and_holes() {
        let (dark, w, h) = mask(&[
            "..........................",
            ".######....#....#######...",
            ".#....#...###...#.#.#.#...",
            ".#.##.#....#....#######...",
            ".#....#.........#.....#...",
            ".######.........#######...",
            "..........................",
        ]);
        let labelled = components(&dark, w, h);
        let mut found: Vec<(usize, usize, usize, usize)> = labelled
            .components
            .iter()
            .map(|c| (c.x0, c.y0, c.pixels, c.holes()))
            .collect();
        found.sort();
        // A ring around a blob (the blob is a component of its own), a plus sign, and
        // a ladder of four holes.
        assert_eq!(
            found,
            vec![(1, 1, 18, 1), (3, 3, 2, 0), (10, 1, 5, 0), (16, 1, 27, 4)]
        );
    }

    #[test]
    fn a_diagonal_touch_does_not_join_components() {
        let (dark, w, h) = mask(&["#...", ".#..", "..##"]);
        let labelled = components(&dark, w, h);
        assert_eq!(labelled.components.len(), 3);
        assert!(labelled.components.iter().all(|c| c.holes() == 0));
    }

    #[test]
    fn the_3x3_spread_is_the_neighbourhood_extreme() {
        let mut state = 12345u32;
        for (tw, th) in [(1, 1), (1, 5), (7, 1), (9, 6)] {
            let grid: Vec<u8> = (0..tw * th)
                .map(|_| {
                    state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                    (state >> 16) as u8
                })
                .collect();
            let lo = spread_3x3(&grid, tw, th, u8::min);
            let hi = spread_3x3(&grid, tw, th, u8::max);
            for ty in 0..th {
                for tx in 0..tw {
                    let (mut a, mut b) = (255u8, 0u8);
                    for ny in ty.saturating_sub(1)..(ty + 2).min(th) {
                        for nx in tx.saturating_sub(1)..(tx + 2).min(tw) {
                            a = a.min(grid[ny * tw + nx]);
                            b = b.max(grid[ny * tw + nx]);
                        }
                    }
                    assert_eq!((lo[ty * tw + tx], hi[ty * tw + tx]), (a, b), "{tw}x{th}");
                }
            }
        }
    }
}
