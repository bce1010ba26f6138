//! The accordance mosaic (spec §4.3, the first paper's Algorithm 2): per level, layers
//! `M` (u8 value), `V` (validity) and `W` (u16 accordance weight, saturating), stored as
//! square tiles so that a kilometres-long tunnel builds in bounded memory (least
//! recently used tiles spill to disk).

mod build;
mod simd;
mod tiles;

pub use build::{
    BuildError, BuildOptions, BuildProgress, BuildStage, BuiltMap, FrameJob, FramePoses,
    IncrementalBuild, build_from_jobs, build_mosaics, frame_jobs,
};
pub use tiles::{Tile, TileStore};

use crate::grid::PixelRect;
use crate::preprocess::{I0, PreparedFrame};

/// The accordance rule for one pixel: the new `(M, V, W)` after a frame value `i`.
#[inline]
pub fn accord(m: u8, v: bool, w: u16, i: u8, rule: &AccordRule) -> (u8, bool, u16) {
    if !v {
        return (i, true, 1);
    }
    let disagree = (i <= rule.dark_max && m >= rule.bright_min)
        || (i >= rule.bright_min && m <= rule.dark_max);
    if disagree {
        return (I0 as u8, true, 0);
    }
    let (m32, w32) = (m as u32, w as u32);
    // Rounded to nearest, halves up: add half the divisor (w + 1) before dividing.
    let mean = (m32 * w32 + i as u32 + w32.div_ceil(2)) / (w32 + 1);
    (mean.min(255) as u8, true, w.saturating_add(1))
}

/// Applies the part of a frame over one tile.
#[inline]
fn apply_to_tile(
    frame: &PreparedFrame,
    tile: &mut Tile,
    tx: i64,
    ty: i64,
    tp: i64,
    rule: &AccordRule,
) {
    let rect = frame.rect;
    if rect.is_empty() {
        return;
    }
    let (tc0, tq0) = (tx * tp, ty * tp);
    let (ca, cb) = (
        rect.c0.max(tc0),
        (rect.c0 + rect.width as i64).min(tc0 + tp),
    );
    let (qa, qb) = (
        rect.q0.max(tq0),
        (rect.q0 + rect.height as i64).min(tq0 + tp),
    );
    if ca >= cb || qa >= qb {
        return;
    }
    let len = (cb - ca) as usize;
    for q in qa..qb {
        let s0 = ((q - rect.q0) * rect.width as i64 + (ca - rect.c0)) as usize;
        let (Some(values), Some(valids)) =
            (frame.value.get(s0..s0 + len), frame.valid.get(s0..s0 + len))
        else {
            return;
        };
        let Some((ms, vs, ws)) = tile.row_mut((q - tq0) as usize, (ca - tc0) as usize, len) else {
            return;
        };
        accord_row_dispatch(ms, vs, ws, values, valids, *rule);
    }
}

/// The pixels a run covers: the shortest of its layers and frame rows.
#[inline(always)]
pub(super) fn run_len(ms: &[u8], vs: &[u8], ws: &[u16], values: &[u8], valids: &[u8]) -> usize {
    ms.len()
        .min(vs.len())
        .min(ws.len())
        .min(values.len())
        .min(valids.len())
}

/// The accordance rule over a run of pixels (a tile row under a frame row), written
/// without branches so that it vectorises; identical to [`accord`] (tested
/// exhaustively). Pixels with `valid == 0` are left as they are.
#[inline(always)]
pub(super) fn accord_row(
    ms: &mut [u8],
    vs: &mut [u8],
    ws: &mut [u16],
    values: &[u8],
    valids: &[u8],
    rule: AccordRule,
) {
    let (dark, bright) = (rule.dark_max, rule.bright_min);
    let n = run_len(ms, vs, ws, values, valids);
    for k in 0..n {
        let (m, v, w, i, ok) = (ms[k], vs[k], ws[k], values[k], valids[k]);
        let disagree = ((i <= dark) & (m >= bright)) | ((i >= bright) & (m <= dark));
        let sum = m as u32 * w as u32 + i as u32;
        // Round half up. A true fraction k/(w+1) is at least 1/(2(w+1)) away from a half
        // unless it is one (then the quotient is exact); f32 division errs by at most
        // 255·2⁻²⁴, so it decides correctly for w < 16 000; above, f64 does.
        let mean = if w < 16_000 {
            ((sum as f32 / (w as f32 + 1.0)) + 0.5) as u32
        } else {
            ((sum as f64 / (w as f64 + 1.0)) + 0.5) as u32
        };
        let agreed_m = mean.min(255) as u8;
        let (new_m, new_w) = if v == 0 {
            (i, 1)
        } else if disagree {
            (I0 as u8, 0)
        } else {
            (agreed_m, w.saturating_add(1))
        };
        let take = ok != 0;
        ms[k] = if take { new_m } else { m };
        ws[k] = if take { new_w } else { w };
        vs[k] = if take { 1 } else { v };
    }
}

/// [`accord_row`], with AVX2 where the processor has it (see [`simd`]).
fn accord_row_dispatch(
    ms: &mut [u8],
    vs: &mut [u8],
    ws: &mut [u16],
    values: &[u8],
    valids: &[u8],
    rule: AccordRule,
) {
    if !simd::accord_row(ms, vs, ws, values, valids, rule) {
        accord_row(ms, vs, ws, values, valids, rule)
    }
}

/// The dark/bright thresholds of the accordance test for a tolerance `tau`:
/// dark is `<= I0 - tau`, bright `>= I0 + tau`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AccordRule {
    pub dark_max: u8,
    pub bright_min: u8,
}

impl AccordRule {
    pub fn new(tau: f64) -> Self {
        let i0 = I0 as f64;
        Self {
            dark_max: (i0 - tau).floor().clamp(0.0, 255.0) as u8,
            bright_min: (i0 + tau).ceil().clamp(0.0, 255.0) as u8,
        }
    }
}

/// One level's mosaic.
pub struct LevelMosaic {
    pub level: Option<String>,
    pub resolution_m: f64,
    pub rule: AccordRule,
    pub tiles: TileStore,
    /// Union of all footprints added so far.
    pub bounds: PixelRect,
    pub frames_added: usize,
    /// Where a later run found the ceiling changed (maps of several runs, spec §4.7).
    pub change: Option<ChangeLayer>,
    /// The back's relief the frames were projected onto (spec §4.3.1); `None`: the
    /// nominal plane.
    pub relief: Option<std::sync::Arc<crate::relief::Relief>>,
}

/// The `change` layer of a level: the square cells (`cell_px` mosaic pixels a side,
/// cell `(cx, cy)` covering columns `cx * cell_px ..` and rows `cy * cell_px ..` of the
/// global grid) where a later run's ceiling differs from the map before it, each with
/// the run (index into the build's runs) that changed it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChangeLayer {
    pub cell_px: u32,
    pub cells: std::collections::BTreeMap<(i64, i64), usize>,
}

impl ChangeLayer {
    /// Whether mosaic pixel `(c, q)` lies in a changed cell.
    pub fn contains_pixel(&self, c: i64, q: i64) -> bool {
        let p = self.cell_px.max(1) as i64;
        self.cells.contains_key(&(c.div_euclid(p), q.div_euclid(p)))
    }
}

impl LevelMosaic {
    pub fn new(level: Option<String>, resolution_m: f64, tau: f64, tiles: TileStore) -> Self {
        Self {
            level,
            resolution_m,
            rule: AccordRule::new(tau),
            tiles,
            bounds: PixelRect {
                c0: 0,
                q0: 0,
                width: 0,
                height: 0,
            },
            frames_added: 0,
            change: None,
            relief: None,
        }
    }

    /// Adds one prepared frame and returns the rectangle it touched.
    pub fn add_frame(&mut self, frame: &PreparedFrame) -> std::io::Result<PixelRect> {
        Ok(self.add_frames(&[frame])?.pop().unwrap_or(frame.rect))
    }

    /// Adds frames in order and returns the rectangle each touched. Tiles are updated
    /// in parallel, each by all the frames over it in order, so the result is the same
    /// as adding the frames one by one.
    pub fn add_frames(&mut self, frames: &[&PreparedFrame]) -> std::io::Result<Vec<PixelRect>> {
        let tp = self.tiles.tile_px as i64;
        let mut keys = std::collections::BTreeSet::new();
        for f in frames {
            keys.extend(f.rect.tile_keys(tp).into_iter().map(|(tx, ty)| (ty, tx)));
        }
        let mut work: Vec<((i64, i64), Tile)> = Vec::with_capacity(keys.len());
        for &(ty, tx) in &keys {
            work.push(((tx, ty), self.tiles.take((tx, ty))?));
        }
        let rule = self.rule;
        use rayon::prelude::*;
        work.par_iter_mut().for_each(|((tx, ty), tile)| {
            for frame in frames {
                apply_to_tile(frame, tile, *tx, *ty, tp, &rule);
            }
        });
        for (key, tile) in work {
            self.tiles.put(key, tile);
        }
        for f in frames.iter().filter(|f| !f.rect.is_empty()) {
            self.bounds = self.bounds.union(&f.rect);
            self.frames_added += 1;
        }
        self.tiles.after_frame()?;
        Ok(frames.iter().map(|f| f.rect).collect())
    }

    /// Reads the layers over a rectangle: `(M, V, W)` row-major, zeros where nothing
    /// was ever added.
    pub fn read_rect(&mut self, rect: PixelRect) -> std::io::Result<(Vec<u8>, Vec<u8>, Vec<u16>)> {
        let n = rect.width as usize * rect.height as usize;
        let (mut m, mut v, mut w) = (vec![0u8; n], vec![0u8; n], vec![0u16; n]);
        let tp = self.tiles.tile_px as i64;
        if rect.is_empty() {
            return Ok((m, v, w));
        }
        let (c1, q1) = (rect.c0 + rect.width as i64, rect.q0 + rect.height as i64);
        for (tx, ty) in rect.tile_keys(tp) {
            let Some(tile) = self.tiles.get((tx, ty))? else {
                continue;
            };
            let (tc0, tq0) = (tx * tp, ty * tp);
            let (tm, tv, tw) = tile.layers();
            let (ca, cb) = (rect.c0.max(tc0), c1.min(tc0 + tp));
            for q in rect.q0.max(tq0)..q1.min(tq0 + tp) {
                let src = ((q - tq0) * tp + (ca - tc0)) as usize;
                let dst = ((q - rect.q0) * rect.width as i64 + (ca - rect.c0)) as usize;
                let len = (cb - ca) as usize;
                m[dst..dst + len].copy_from_slice(&tm[src..src + len]);
                v[dst..dst + len].copy_from_slice(&tv[src..src + len]);
                w[dst..dst + len].copy_from_slice(&tw[src..src + len]);
            }
        }
        Ok((m, v, w))
    }

    /// World x of the left edge and y of the top edge of the level's bounds.
    pub fn origin(&self) -> (f64, f64) {
        (
            self.bounds.c0 as f64 * self.resolution_m,
            -(self.bounds.q0 as f64) * self.resolution_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE_TAU_10: AccordRule = AccordRule {
        dark_max: 117,
        bright_min: 137,
    };

    #[test]
    fn thresholds_follow_tau() {
        assert_eq!(AccordRule::new(10.0), RULE_TAU_10);
        assert_eq!(
            AccordRule::new(10.5),
            AccordRule {
                dark_max: 116,
                bright_min: 138
            }
        );
    }

    #[test]
    fn first_visit_takes_the_value() {
        assert_eq!(accord(0, false, 0, 200, &RULE_TAU_10), (200, true, 1));
    }

    #[test]
    fn agreeing_values_average_by_weight() {
        // (100*3 + 120) / 4 = 105; both dark-ish but not "dark vs bright".
        assert_eq!(accord(100, true, 3, 120, &RULE_TAU_10), (105, true, 4));
        // Rounded to nearest: (100 + 101) / 2 = 100.5 -> 101.
        assert_eq!(accord(100, true, 1, 101, &RULE_TAU_10), (101, true, 2));
    }

    #[test]
    fn neutral_values_agree_with_dark_and_bright() {
        // 127 is neither dark nor bright: it agrees with a dark and with a bright pixel.
        assert_eq!(accord(60, true, 1, 127, &RULE_TAU_10), (94, true, 2));
        assert_eq!(accord(200, true, 1, 127, &RULE_TAU_10), (164, true, 2));
        // Just inside the tolerance on either side still agrees.
        assert_eq!(accord(118, true, 1, 136, &RULE_TAU_10), (127, true, 2));
    }

    #[test]
    fn conflict_resets_to_neutral_with_no_weight() {
        assert_eq!(accord(60, true, 5, 200, &RULE_TAU_10), (127, true, 0));
        assert_eq!(accord(200, true, 5, 117, &RULE_TAU_10), (127, true, 0));
        // After a conflict the next agreeing value is taken as is (weight 0).
        assert_eq!(accord(127, true, 0, 90, &RULE_TAU_10), (90, true, 1));
    }

    #[test]
    fn row_rule_equals_the_rule() {
        let rule = AccordRule::new(10.0);
        let weights: Vec<u16> = (0..=400)
            .chain(16_000..=16_500)
            .chain(65_000..=65_535)
            .collect();
        for m in 0..=255u8 {
            let n = 256 * weights.len();
            let mut ms = vec![m; n];
            let mut vs = vec![1u8; n];
            let mut ws: Vec<u16> = (0..n).map(|k| weights[k / 256]).collect();
            let values: Vec<u8> = (0..n).map(|k| (k % 256) as u8).collect();
            accord_row_dispatch(&mut ms, &mut vs, &mut ws, &values, &vec![1; n], rule);
            for k in 0..n {
                let (em, _, ew) = accord(m, true, weights[k / 256], values[k], &rule);
                assert_eq!(
                    (ms[k], ws[k]),
                    (em, ew),
                    "m={m} i={} w={}",
                    values[k],
                    weights[k / 256]
                );
            }
            // Visited and unvisited pixels side by side, some not in the frame.
            let mut ms = vec![m; 256];
            let mut vs: Vec<u8> = (0..256).map(|k| (k % 5 != 0) as u8).collect();
            let mut ws: Vec<u16> = (0..256)
                .map(|k| [0, 3, 15_999, 16_000, 65_535][k % 5])
                .collect();
            let values: Vec<u8> = (0..=255).rev().collect();
            let valids: Vec<u8> = (0..256).map(|k| (k % 7 != 0) as u8).collect();
            let before = (ms.clone(), vs.clone(), ws.clone());
            accord_row_dispatch(&mut ms, &mut vs, &mut ws, &values, &valids, rule);
            for k in 0..256 {
                let expect = if valids[k] != 0 {
                    let (em, ev, ew) = accord(m, before.1[k] != 0, before.2[k], values[k], &rule);
                    (em, ev as u8, ew)
                } else {
                    (before.0[k], before.1[k], before.2[k])
                };
                assert_eq!((ms[k], vs[k], ws[k]), expect, "m={m} k={k}");
            }
            // First visits and invalid pixels.
            let mut ms = vec![m; 256];
            let mut vs = vec![0u8; 256];
            let mut ws = vec![0u16; 256];
            let values: Vec<u8> = (0..=255).collect();
            let valids: Vec<u8> = (0..256).map(|k| (k % 3 != 0) as u8).collect();
            accord_row_dispatch(&mut ms, &mut vs, &mut ws, &values, &valids, rule);
            for k in 0..256 {
                let expect = if k % 3 != 0 {
                    (values[k], 1, 1)
                } else {
                    (m, 0, 0)
                };
                assert_eq!((ms[k], vs[k], ws[k]), expect);
            }
        }
    }

    #[test]
    fn weight_saturates() {
        assert_eq!(
            accord(100, true, u16::MAX, 100, &RULE_TAU_10),
            (100, true, u16::MAX)
        );
        assert_eq!(
            accord(100, true, u16::MAX - 1, 100, &RULE_TAU_10).2,
            u16::MAX
        );
    }

    #[test]
    fn add_frame_updates_only_its_footprint_across_tiles() {
        let store = TileStore::in_memory(32, 64);
        let mut level = LevelMosaic::new(None, 0.01, 10.0, store);
        let rect = PixelRect {
            c0: -5,
            q0: 30,
            width: 40,
            height: 3,
        };
        let n = 120;
        let frame = PreparedFrame {
            rect,
            value: vec![200; n],
            valid: (0..n).map(|i| (i % 7 != 0) as u8).collect(),
        };
        assert_eq!(level.add_frame(&frame).unwrap(), rect);
        let (m, v, w) = level.read_rect(rect).unwrap();
        for i in 0..n {
            let expect_valid = i % 7 != 0;
            assert_eq!(v[i] == 1, expect_valid);
            assert_eq!(m[i], if expect_valid { 200 } else { 0 });
            assert_eq!(w[i], expect_valid as u16);
        }
        // Outside the footprint nothing changed.
        let (_, v, _) = level
            .read_rect(PixelRect {
                c0: -5,
                q0: 33,
                width: 40,
                height: 5,
            })
            .unwrap();
        assert!(v.iter().all(|&x| x == 0));
        let dark = PreparedFrame {
            rect,
            value: vec![50; n],
            valid: vec![1; n],
        };
        level.add_frame(&dark).unwrap();
        let (m, _, w) = level.read_rect(rect).unwrap();
        assert_eq!((m[1], w[1]), (127, 0), "dark against bright: conflict");
        assert_eq!((m[0], w[0]), (50, 1), "first visit");
    }
}
