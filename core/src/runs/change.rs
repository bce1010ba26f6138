//! Change between runs (spec §4.7): a later run's mosaic compared with the map of the
//! runs before it, cell by cell, under the accordance rule; connected areas of changed
//! cells of at least `change.min_area_m2` are changes. Then the run's mosaic is merged
//! into the map: the accordance rule between the two mosaics, the later run's
//! appearance where it changed.

pub use crate::map::Change;
use crate::mosaic::{AccordRule, ChangeLayer, LevelMosaic, Tile};
use crate::params::ChangeParams;
use crate::preprocess::I0;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// What comparing a run's mosaic with the map found on one level.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    pub changes: Vec<Change>,
    /// The cells the run's appearance replaces the map's in (the changes, one cell
    /// wider).
    pub replace: BTreeSet<(i64, i64)>,
    /// Area the run saw and the map had not: the map's extension, m².
    pub new_area_m2: f64,
    /// Area both saw, m².
    pub overlap_m2: f64,
    /// Of the pixels both saw, the fraction that conflict: the noise level where
    /// nothing changed.
    pub conflict: f64,
}

/// What one cell (or a neighbourhood of cells) holds: pixels both mosaics saw, of
/// those conflicting under the accordance rule, pixels only the run saw, and the sums
/// of the two mosaics' values over the shared pixels for their correlation.
#[derive(Clone, Copy, Debug, Default)]
struct CellStats {
    both: u32,
    conflict: u32,
    only: u32,
    sa: f64,
    sb: f64,
    saa: f64,
    sbb: f64,
    sab: f64,
}

impl CellStats {
    fn add(&mut self, o: &CellStats) {
        self.both += o.both;
        self.conflict += o.conflict;
        self.only += o.only;
        self.sa += o.sa;
        self.sb += o.sb;
        self.saa += o.saa;
        self.sbb += o.sbb;
        self.sab += o.sab;
    }

    /// The normalised cross-correlation of the two mosaics over the shared pixels
    /// (1 where either is flat: no evidence of a change).
    fn correlation(&self) -> f64 {
        let n = self.both as f64;
        if n < 2.0 {
            return 1.0;
        }
        let va = self.saa - self.sa * self.sa / n;
        let vb = self.sbb - self.sb * self.sb / n;
        if va <= 1e-9 * n || vb <= 1e-9 * n {
            return 1.0;
        }
        (self.sab - self.sa * self.sb / n) / (va * vb).sqrt()
    }
}

fn disagree(a: u8, b: u8, rule: &AccordRule) -> bool {
    (a <= rule.dark_max && b >= rule.bright_min) || (a >= rule.bright_min && b <= rule.dark_max)
}

/// Tiles handled at once: enough for the cores, few enough for memory.
const TILE_BATCH: usize = 64;

/// Compares `run` (one run's mosaic of a level) with `map` (the same level of the runs
/// before it). A pixel counts where it is valid with some weight in both. A cell is
/// changed where, over its neighbourhood of 3 x 3 cells, enough of those pixels
/// conflict under the accordance rule and the two mosaics do not correlate (the same
/// ceiling seen on another day correlates strongly, whatever the lighting, a
/// re-sprayed patch not at all). Changed cells are opened with a square
/// `change.min_width_m` wide (a hanging cable seen from another side conflicts along a
/// strip, not over an area), and connected areas of at least `change.min_area_m2` are
/// the changes.
pub fn compare(
    map: &mut LevelMosaic,
    run: &mut LevelMosaic,
    run_index: usize,
    params: &ChangeParams,
) -> std::io::Result<Comparison> {
    let r = map.resolution_m;
    let cell_px = ((params.cell_m / r).round() as i64).max(1);
    let rule = map.rule;
    let tp = run.tiles.tile_px as i64;
    let mut cells: HashMap<(i64, i64), CellStats> = HashMap::new();
    let keys = run.tiles.keys();
    for batch in keys.chunks(TILE_BATCH) {
        let mut work: Vec<((i64, i64), Tile, Option<Tile>)> = Vec::with_capacity(batch.len());
        for &key in batch {
            let theirs = run.tiles.take(key)?;
            let ours = match map.tiles.get(key)? {
                Some(_) => Some(map.tiles.take(key)?),
                None => None,
            };
            work.push((key, theirs, ours));
        }
        use rayon::prelude::*;
        let counted: Vec<HashMap<(i64, i64), CellStats>> = work
            .par_iter()
            .map(|((tx, ty), theirs, ours)| {
                count_tile(*tx, *ty, tp, cell_px, theirs, ours.as_ref(), &rule)
            })
            .collect();
        for part in counted {
            for (k, c) in part {
                cells.entry(k).or_default().add(&c);
            }
        }
        for (key, theirs, ours) in work {
            run.tiles.put(key, theirs);
            if let Some(t) = ours {
                map.tiles.put(key, t);
            }
        }
        run.tiles.after_frame()?;
        map.tiles.after_frame()?;
    }
    let cell_area = (cell_px as f64 * r).powi(2);
    let pixel_area = r * r;
    let full = (cell_px * cell_px) as f64;
    let mut total = CellStats::default();
    for c in cells.values() {
        total.add(c);
    }
    let mut changed: BTreeSet<(i64, i64)> = BTreeSet::new();
    for &(cx, cy) in cells.keys() {
        let mut around = CellStats::default();
        for dy in -1..=1 {
            for dx in -1..=1 {
                if let Some(c) = cells.get(&(cx + dx, cy + dy)) {
                    around.add(c);
                }
            }
        }
        if (around.both as f64) < 0.3 * 9.0 * full {
            continue;
        }
        let conflict = around.conflict as f64 / around.both as f64;
        let correlation = around.correlation();
        if conflict >= params.min_conflict && correlation <= params.max_correlation {
            changed.insert((cx, cy));
        }
    }
    let radius = ((params.min_width_m / params.cell_m.max(1e-9)).ceil() as i64 - 1).max(0) / 2;
    // The opened cells are the seeds; the changed cells joined to them are the change
    // (an opening alone would shave its edges), its holes closed.
    let seeds = opening(&changed, radius);
    let changed = closing(&reconstruct(&seeds, &changed));
    let mut out = Comparison {
        new_area_m2: total.only as f64 * pixel_area,
        overlap_m2: total.both as f64 * pixel_area,
        conflict: if total.both > 0 {
            total.conflict as f64 / total.both as f64
        } else {
            0.0
        },
        ..Default::default()
    };
    for component in components(&changed) {
        let area = component.len() as f64 * cell_area;
        if area < params.min_area_m2 || area <= 0.0 {
            continue;
        }
        // An area, not a strip with a wider spot: most of it is at least
        // `min_width_m` wide.
        let wide = component.iter().filter(|c| seeds.contains(c)).count();
        if 2 * wide < component.len() {
            continue;
        }
        let (mut cx0, mut cy0, mut cx1, mut cy1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        let mut inside = CellStats::default();
        for &(cx, cy) in &component {
            cx0 = cx0.min(cx);
            cx1 = cx1.max(cx);
            cy0 = cy0.min(cy);
            cy1 = cy1.max(cy);
            if let Some(c) = cells.get(&(cx, cy)) {
                inside.add(c);
            }
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let n = (cx + dx, cy + dy);
                    if cells.get(&n).is_some_and(|c| c.both + c.only > 0) {
                        out.replace.insert(n);
                    }
                }
            }
        }
        let size = cell_px as f64 * r;
        // Millimetres and square centimetres: what a cell grid can say.
        let mm = |v: f64| (v * 1e3).round() / 1e3;
        out.changes.push(Change {
            level: map.level.clone(),
            run: run_index,
            x_min: mm(cx0 as f64 * size),
            x_max: mm((cx1 + 1) as f64 * size),
            y_min: mm(-((cy1 + 1) as f64) * size),
            y_max: mm(-(cy0 as f64) * size),
            area_m2: (area * 1e4).round() / 1e4,
            conflict: if inside.both > 0 {
                (inside.conflict as f64 / inside.both as f64 * 1e4).round() / 1e4
            } else {
                0.0
            },
        });
    }
    Ok(out)
}

/// Counts one tile of the run against the map's tile at the same place.
fn count_tile(
    tx: i64,
    ty: i64,
    tp: i64,
    cell_px: i64,
    theirs: &Tile,
    ours: Option<&Tile>,
    rule: &AccordRule,
) -> HashMap<(i64, i64), CellStats> {
    let mut out: HashMap<(i64, i64), CellStats> = HashMap::new();
    let (rm, rv, rw) = theirs.layers();
    let (c0, q0) = (tx * tp, ty * tp);
    for row in 0..tp {
        let q = q0 + row;
        let cy = q.div_euclid(cell_px);
        for col in 0..tp {
            let i = (row * tp + col) as usize;
            let (Some(&m), Some(&v), Some(&w)) = (rm.get(i), rv.get(i), rw.get(i)) else {
                continue;
            };
            if v == 0 || w == 0 {
                continue;
            }
            let key = ((c0 + col).div_euclid(cell_px), cy);
            let seen_by_map = ours.and_then(|t| {
                let (m, v, w) = t.layers();
                Some((*m.get(i)?, *v.get(i)?, *w.get(i)?))
            });
            let e = out.entry(key).or_default();
            match seen_by_map {
                Some((pm, pv, pw)) if pv != 0 => {
                    if pw > 0 {
                        let (a, b) = (m as f64, pm as f64);
                        e.both += 1;
                        e.conflict += disagree(pm, m, rule) as u32;
                        e.sa += a;
                        e.sb += b;
                        e.saa += a * a;
                        e.sbb += b * b;
                        e.sab += a * b;
                    }
                }
                _ => e.only += 1,
            }
        }
    }
    out
}

/// Cells kept where a square of `2 radius + 1` changed cells a side holds them
/// (erosion, then dilation): strips narrower than that are not changes.
fn opening(cells: &BTreeSet<(i64, i64)>, radius: i64) -> BTreeSet<(i64, i64)> {
    let square = move |(x, y): (i64, i64)| {
        (-radius..=radius).flat_map(move |dy| (-radius..=radius).map(move |dx| (x + dx, y + dy)))
    };
    let eroded: Vec<(i64, i64)> = cells
        .iter()
        .copied()
        .filter(|&c| square(c).all(|n| cells.contains(&n)))
        .collect();
    eroded.into_iter().flat_map(square).collect()
}

/// The cells of `mask` 8-connected to a cell of `seeds`.
fn reconstruct(seeds: &BTreeSet<(i64, i64)>, mask: &BTreeSet<(i64, i64)>) -> BTreeSet<(i64, i64)> {
    let mut out: BTreeSet<(i64, i64)> = seeds.intersection(mask).copied().collect();
    let mut stack: Vec<(i64, i64)> = out.iter().copied().collect();
    while let Some((x, y)) = stack.pop() {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let n = (x + dx, y + dy);
                if mask.contains(&n) && out.insert(n) {
                    stack.push(n);
                }
            }
        }
    }
    out
}

/// The cells with their one-cell holes and notches filled (dilation, then erosion).
fn closing(cells: &BTreeSet<(i64, i64)>) -> BTreeSet<(i64, i64)> {
    let square =
        |(x, y): (i64, i64)| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dx| (x + dx, y + dy)));
    let dilated: BTreeSet<(i64, i64)> = cells.iter().copied().flat_map(square).collect();
    dilated
        .iter()
        .copied()
        .filter(|&c| square(c).all(|n| dilated.contains(&n)))
        .collect()
}

/// The 8-connected components of a set of cells, each sorted.
fn components(cells: &BTreeSet<(i64, i64)>) -> Vec<Vec<(i64, i64)>> {
    let mut seen: BTreeSet<(i64, i64)> = BTreeSet::new();
    let mut out = Vec::new();
    for &start in cells {
        if !seen.insert(start) {
            continue;
        }
        let mut component = vec![start];
        let mut stack = vec![start];
        while let Some((x, y)) = stack.pop() {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let n = (x + dx, y + dy);
                    if cells.contains(&n) && seen.insert(n) {
                        component.push(n);
                        stack.push(n);
                    }
                }
            }
        }
        component.sort();
        out.push(component);
    }
    out
}

/// Merges a run's mosaic into the map of the runs before it. Where both saw a pixel,
/// the accordance rule between the two: agreeing values are averaged by their weights,
/// conflicting ones become neutral with no weight. Inside `replace` (cells of
/// `cell_px` pixels) the run's values are taken as they are: the ceiling changed and
/// the map shows it as it is now.
pub fn merge(
    map: &mut LevelMosaic,
    run: &mut LevelMosaic,
    replace: &BTreeSet<(i64, i64)>,
    cell_px: u32,
) -> std::io::Result<()> {
    let rule = map.rule;
    let tp = run.tiles.tile_px as i64;
    if map.tiles.tile_px != run.tiles.tile_px {
        return Err(std::io::Error::other(
            "the runs' mosaics have different tile sizes",
        ));
    }
    let cell = cell_px.max(1) as i64;
    let keys = run.tiles.keys();
    for batch in keys.chunks(TILE_BATCH) {
        let mut work: Vec<((i64, i64), Tile, Tile)> = Vec::with_capacity(batch.len());
        for &key in batch {
            work.push((key, run.tiles.take(key)?, map.tiles.take(key)?));
        }
        use rayon::prelude::*;
        work.par_iter_mut().for_each(|((tx, ty), theirs, ours)| {
            let (rm, rv, rw) = theirs.layers();
            let (c0, q0) = (*tx * tp, *ty * tp);
            for row in 0..tp as usize {
                let start = row * tp as usize;
                let cy = (q0 + row as i64).div_euclid(cell);
                let Some((pm, pv, pw)) = ours.row_mut(row, 0, tp as usize) else {
                    continue;
                };
                for col in 0..tp as usize {
                    let i = start + col;
                    let (Some(&m), Some(&v), Some(&w)) = (rm.get(i), rv.get(i), rw.get(i)) else {
                        continue;
                    };
                    if v == 0 {
                        continue;
                    }
                    let key = ((c0 + col as i64).div_euclid(cell), cy);
                    if pv[col] == 0 || replace.contains(&key) {
                        (pm[col], pv[col], pw[col]) = (m, 1, w);
                    } else if disagree(pm[col], m, &rule) {
                        (pm[col], pw[col]) = (I0 as u8, 0);
                    } else {
                        let total = pw[col] as u32 + w as u32;
                        let sum = pm[col] as u32 * pw[col] as u32 + m as u32 * w as u32;
                        pm[col] = (sum + total / 2)
                            .checked_div(total)
                            .map_or(m, |mean| mean.min(255) as u8);
                        pw[col] = total.min(u16::MAX as u32) as u16;
                    }
                }
            }
        });
        for (key, theirs, ours) in work {
            run.tiles.put(key, theirs);
            map.tiles.put(key, ours);
        }
        map.tiles.after_frame()?;
        run.tiles.after_frame()?;
    }
    map.bounds = map.bounds.union(&run.bounds);
    map.frames_added += run.frames_added;
    Ok(())
}

/// The area a level's mosaic covers (valid pixels), m².
pub fn valid_area_m2(mosaic: &mut LevelMosaic) -> std::io::Result<f64> {
    let mut count = 0u64;
    for key in mosaic.tiles.keys() {
        if let Some(tile) = mosaic.tiles.get(key)? {
            count += tile.layers().1.iter().filter(|&&v| v != 0).count() as u64;
        }
    }
    Ok(count as f64 * mosaic.resolution_m * mosaic.resolution_m)
}

/// Adds a comparison's changed cells to the level's `change` layer.
pub fn mark_changes(
    map: &mut LevelMosaic,
    comparison: &Comparison,
    run_index: usize,
    cell_px: u32,
) {
    let layer = map.change.get_or_insert_with(|| ChangeLayer {
        cell_px,
        cells: BTreeMap::new(),
    });
    for &key in &comparison.replace {
        layer.cells.insert(key, run_index);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::PixelRect;
    use crate::mosaic::TileStore;

    const R: f64 = 0.01;

    /// A level whose pixels `(c, q)` in `rect` take `value(c, q)` (weight 3).
    fn level(rect: PixelRect, value: &dyn Fn(i64, i64) -> u8) -> LevelMosaic {
        let mut mosaic =
            LevelMosaic::new(Some("L1".into()), R, 10.0, TileStore::in_memory(64, 10_000));
        for (tx, ty) in rect.tile_keys(64) {
            let mut tile = mosaic.tiles.take((tx, ty)).unwrap();
            let (m, v, w) = tile.layers_mut();
            for row in 0..64i64 {
                for col in 0..64i64 {
                    let (c, q) = (tx * 64 + col, ty * 64 + row);
                    let inside = c >= rect.c0
                        && c < rect.c0 + rect.width as i64
                        && q >= rect.q0
                        && q < rect.q0 + rect.height as i64;
                    if inside {
                        let i = (row * 64 + col) as usize;
                        (m[i], v[i], w[i]) = (value(c, q), 1, 3);
                    }
                }
            }
            mosaic.tiles.put((tx, ty), tile);
        }
        mosaic.bounds = rect;
        mosaic.frames_added = 10;
        mosaic
    }

    /// Rock-like texture: blobs a few centimetres across, values spread around 127.
    fn rock(seed: u64) -> impl Fn(i64, i64) -> u8 {
        move |c, q| {
            let cell = |a: i64, b: i64| {
                let h = crate::rng::mix(seed ^ ((a as u64) << 32) ^ (b as u64 & 0xffff_ffff));
                (h % 160) as f64 + 47.0
            };
            // Bilinear between 4 px lattice values.
            let (a, b) = (c.div_euclid(4), q.div_euclid(4));
            let (fa, fb) = (c.rem_euclid(4) as f64 / 4.0, q.rem_euclid(4) as f64 / 4.0);
            let top = cell(a, b) * (1.0 - fa) + cell(a + 1, b) * fa;
            let bottom = cell(a, b + 1) * (1.0 - fa) + cell(a + 1, b + 1) * fa;
            (top * (1.0 - fb) + bottom * fb) as u8
        }
    }

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> PixelRect {
        // World y up, rows down.
        PixelRect {
            c0: (x0 / R).round() as i64,
            q0: (-y1 / R).round() as i64,
            width: ((x1 - x0) / R).round() as u32,
            height: ((y1 - y0) / R).round() as u32,
        }
    }

    fn inside(r: PixelRect, c: i64, q: i64) -> bool {
        c >= r.c0 && c < r.c0 + r.width as i64 && q >= r.q0 && q < r.q0 + r.height as i64
    }

    #[test]
    fn the_same_ceiling_again_is_no_change_and_merges_by_weight() {
        let area = rect(0.0, -1.5, 5.0, 1.5);
        let old = rock(1);
        let mut map = level(area, &old);
        // The same rock, a little noisy, and half a metre more of tunnel.
        let mut run = level(rect(0.0, -1.5, 5.5, 1.5), &|c, q| {
            let n = (crate::rng::mix((c * 7919 + q) as u64) % 7) as i64 - 3;
            (old(c, q) as i64 + n).clamp(0, 255) as u8
        });
        let params = ChangeParams::default();
        let found = compare(&mut map, &mut run, 1, &params).unwrap();
        assert!(found.changes.is_empty(), "{:?}", found.changes);
        assert!(found.conflict < 0.01, "{}", found.conflict);
        assert!(
            (found.new_area_m2 - 1.5).abs() < 0.05,
            "{}",
            found.new_area_m2
        );
        assert!((found.overlap_m2 - 15.0).abs() < 0.05);
        merge(&mut map, &mut run, &found.replace, 10).unwrap();
        let (m, v, w) = map.read_rect(rect(1.0, 0.0, 1.1, 0.1)).unwrap();
        assert!(v.iter().all(|&x| x == 1));
        assert!(w.iter().all(|&x| x == 6), "weights add");
        let c0 = (1.0 / R) as i64;
        let q0 = (-0.1 / R) as i64;
        for (k, &value) in m.iter().enumerate() {
            let (c, q) = (c0 + (k % 10) as i64, q0 + (k / 10) as i64);
            assert!((value as i64 - old(c, q) as i64).abs() <= 2);
        }
        assert_eq!(map.bounds, rect(0.0, -1.5, 5.5, 1.5));
    }

    #[test]
    fn a_resprayed_patch_is_one_change_and_takes_the_new_look() {
        let area = rect(0.0, -1.5, 6.0, 1.5);
        let patch = rect(2.0, -0.6, 3.2, 0.6);
        let (old, new) = (rock(1), rock(2));
        let mut map = level(area, &old);
        let mut run = level(area, &|c, q| {
            if inside(patch, c, q) {
                new(c, q)
            } else {
                old(c, q)
            }
        });
        let found = compare(&mut map, &mut run, 1, &ChangeParams::default()).unwrap();
        assert_eq!(found.changes.len(), 1, "{:?}", found.changes);
        let change = &found.changes[0];
        for (got, want) in [
            (change.x_min, 2.0),
            (change.x_max, 3.2),
            (change.y_min, -0.6),
            (change.y_max, 0.6),
        ] {
            assert!((got - want).abs() <= 0.15, "{change:?}");
        }
        assert!((change.area_m2 - 1.44).abs() < 0.3, "{change:?}");
        assert_eq!(change.run, 1);
        merge(&mut map, &mut run, &found.replace, 10).unwrap();
        let centre = rect(2.4, -0.2, 2.8, 0.2);
        let (m, _, _) = map.read_rect(centre).unwrap();
        for (k, &value) in m.iter().enumerate() {
            let (c, q) = (centre.c0 + (k % 40) as i64, centre.q0 + (k / 40) as i64);
            assert_eq!(value, new(c, q), "the run's look replaces the map's");
        }
        mark_changes(&mut map, &found, 1, 10);
        let layer = map.change.as_ref().unwrap();
        assert!(layer.contains_pixel(centre.c0, centre.q0));
        assert!(!layer.contains_pixel(rect(5.0, 1.0, 5.1, 1.1).c0, rect(5.0, 1.0, 5.1, 1.1).q0));
    }

    #[test]
    fn a_strip_that_conflicts_is_not_a_change_nor_a_small_patch() {
        let area = rect(0.0, -1.5, 8.0, 1.5);
        // A cable seen from another side: a strip 20 cm wide along the drift; and a
        // loose slab of 0.3 m², under the default smallest change.
        let strip = rect(0.5, 1.0, 7.5, 1.2);
        let slab = rect(3.0, -1.0, 3.55, -0.45);
        let (old, new) = (rock(1), rock(3));
        let mut map = level(area, &old);
        let mut run = level(area, &|c, q| {
            if inside(strip, c, q) || inside(slab, c, q) {
                new(c, q)
            } else {
                old(c, q)
            }
        });
        let found = compare(&mut map, &mut run, 1, &ChangeParams::default()).unwrap();
        assert!(found.changes.is_empty(), "{:?}", found.changes);
        // The same slab counts where the smallest change is smaller.
        let small = ChangeParams {
            min_area_m2: 0.2,
            min_width_m: 0.3,
            ..ChangeParams::default()
        };
        let found = compare(&mut map, &mut run, 1, &small).unwrap();
        assert_eq!(found.changes.len(), 1, "{:?}", found.changes);
        assert!(found.changes[0].x_min >= 2.8 && found.changes[0].x_max <= 3.75);
    }
}
