//! Change between runs (spec §4.7): a later run's mosaic compared with the map of the
//! runs before it, cell by cell, under the accordance rule; connected areas of changed
//! cells of at least `change.min_area_m2` are changes. Then the run's mosaic is merged
//! into the map: the accordance rule between the two mosaics, the later run's
//! appearance where it changed.

use crate::mosaic::{AccordRule, ChangeLayer, LevelMosaic, Tile};
use crate::params::ChangeParams;
use crate::preprocess::I0;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// One change: where a run saw the ceiling differently from the map before it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Change {
    pub level: Option<String>,
    /// Index of the run in the build's `runs`.
    pub run: usize,
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
    pub area_m2: f64,
    /// Of the pixels both saw there, the fraction that conflict.
    pub conflict: f64,
}

impl Change {
    /// The centre of its box, world metres.
    pub fn centre(&self) -> [f64; 2] {
        [
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        ]
    }
}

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

/// Per-cell counts: pixels both saw, of those conflicting, pixels only the run saw.
type Counts = [u32; 3];

fn disagree(a: u8, b: u8, rule: &AccordRule) -> bool {
    (a <= rule.dark_max && b >= rule.bright_min) || (a >= rule.bright_min && b <= rule.dark_max)
}

/// Tiles handled at once: enough for the cores, few enough for memory.
const TILE_BATCH: usize = 64;

/// Compares `run` (one run's mosaic of a level) with `map` (the same level of the runs
/// before it). A pixel counts where it is valid with some weight in both; it
/// conflicts where one is dark and the other bright (the accordance rule).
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
    let mut cells: HashMap<(i64, i64), Counts> = HashMap::new();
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
        let counted: Vec<HashMap<(i64, i64), Counts>> = work
            .par_iter()
            .map(|((tx, ty), theirs, ours)| {
                count_tile(*tx, *ty, tp, cell_px, theirs, ours.as_ref(), &rule)
            })
            .collect();
        for part in counted {
            for (k, c) in part {
                let e = cells.entry(k).or_insert([0; 3]);
                e[0] += c[0];
                e[1] += c[1];
                e[2] += c[2];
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
    let (mut both, mut conflicting, mut only) = (0u64, 0u64, 0u64);
    for c in cells.values() {
        both += c[0] as u64;
        conflicting += c[1] as u64;
        only += c[2] as u64;
    }
    // Candidates: cells whose neighbourhood (3 x 3 cells) conflicts enough.
    let mut candidates: Vec<(i64, i64)> = Vec::new();
    for &(cx, cy) in cells.keys() {
        let (mut b, mut k) = (0u64, 0u64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                if let Some(c) = cells.get(&(cx + dx, cy + dy)) {
                    b += c[0] as u64;
                    k += c[1] as u64;
                }
            }
        }
        if b as f64 >= 0.3 * 9.0 * full && k as f64 >= params.min_conflict * b as f64 {
            candidates.push((cx, cy));
        }
    }
    // A candidate stays where no small displacement explains its conflicts: a cable or
    // pipe hanging below the back, or its relief, seen from another side moves by a few
    // centimetres; a changed surface does not match at any.
    let shift_px = (params.parallax_m / r).round().max(0.0) as i64;
    let mut changed: BTreeSet<(i64, i64)> = BTreeSet::new();
    for chunk in candidates.chunks(256) {
        let mut blocks = Vec::with_capacity(chunk.len());
        for &(cx, cy) in chunk {
            let inner = crate::grid::PixelRect {
                c0: (cx - 1) * cell_px,
                q0: (cy - 1) * cell_px,
                width: 3 * cell_px as u32,
                height: 3 * cell_px as u32,
            };
            let outer = crate::grid::PixelRect {
                c0: inner.c0 - shift_px,
                q0: inner.q0 - shift_px,
                width: inner.width + 2 * shift_px as u32,
                height: inner.height + 2 * shift_px as u32,
            };
            blocks.push(((cx, cy), run.read_rect(inner)?, map.read_rect(outer)?));
        }
        use rayon::prelude::*;
        let kept: Vec<(i64, i64)> = blocks
            .par_iter()
            .filter(|(_, theirs, ours)| {
                let side = 3 * cell_px as usize;
                least_conflict(
                    theirs,
                    ours,
                    side,
                    shift_px as usize,
                    &rule,
                    0.3 * 9.0 * full,
                ) >= params.min_conflict
            })
            .map(|(key, _, _)| *key)
            .collect();
        changed.extend(kept);
        run.tiles.after_frame()?;
        map.tiles.after_frame()?;
    }
    let radius = ((params.min_width_m / params.cell_m.max(1e-9)).ceil() as i64 - 1).max(0) / 2;
    // The opened cells are the seeds; the changed cells joined to them are the change
    // (an opening alone would shave its edges), its holes closed.
    let seeds = opening(&changed, radius);
    let changed = closing(&reconstruct(&seeds, &changed));
    if std::env::var_os("TIMTAM_DEBUG_CHANGE").is_some() {
        eprintln!(
            "change: {} cells, {} candidates, {} changed after the displacement test and opening",
            cells.len(),
            candidates.len(),
            changed.len()
        );
    }
    let mut out = Comparison {
        new_area_m2: only as f64 * pixel_area,
        overlap_m2: both as f64 * pixel_area,
        conflict: if both > 0 {
            conflicting as f64 / both as f64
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
        let (mut b, mut k) = (0u64, 0u64);
        for &(cx, cy) in &component {
            cx0 = cx0.min(cx);
            cx1 = cx1.max(cx);
            cy0 = cy0.min(cy);
            cy1 = cy1.max(cy);
            if let Some(c) = cells.get(&(cx, cy)) {
                b += c[0] as u64;
                k += c[1] as u64;
            }
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let n = (cx + dx, cy + dy);
                    if cells.get(&n).is_some_and(|c| c[0] + c[2] > 0) {
                        out.replace.insert(n);
                    }
                }
            }
        }
        let size = cell_px as f64 * r;
        out.changes.push(Change {
            level: map.level.clone(),
            run: run_index,
            x_min: cx0 as f64 * size,
            x_max: (cx1 + 1) as f64 * size,
            y_min: -((cy1 + 1) as f64) * size,
            y_max: -(cy0 as f64) * size,
            area_m2: area,
            conflict: if b > 0 { k as f64 / b as f64 } else { 0.0 },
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
) -> HashMap<(i64, i64), Counts> {
    let mut out: HashMap<(i64, i64), Counts> = HashMap::new();
    let (rm, rv, rw) = theirs.layers();
    let (c0, q0) = (tx * tp, ty * tp);
    for row in 0..tp {
        let q = q0 + row;
        let cy = q.div_euclid(cell_px);
        for col in 0..tp {
            let i = (row * tp + col) as usize;
            let (Some(&v), Some(&w)) = (rv.get(i), rw.get(i)) else {
                continue;
            };
            if v == 0 || w == 0 {
                continue;
            }
            let c = c0 + col;
            let key = (c.div_euclid(cell_px), cy);
            let seen_by_map = ours.and_then(|t| {
                let (m, v, w) = t.layers();
                Some((*m.get(i)?, *v.get(i)?, *w.get(i)?))
            });
            match seen_by_map {
                Some((pm, pv, pw)) if pv != 0 => {
                    if pw > 0 {
                        let e = out.entry(key).or_insert([0; 3]);
                        e[0] += 1;
                        if disagree(pm, rm[i], rule) {
                            e[1] += 1;
                        }
                    }
                }
                _ => out.entry(key).or_insert([0; 3])[2] += 1,
            }
        }
    }
    out
}

/// The smallest conflict fraction of a block of the run (`side` pixels square) over
/// the map's block displaced by up to `shift` pixels either way (every second pixel),
/// among displacements where at least `min_both` pixels are seen by both. Layers are
/// `(M, V, W)` as [`LevelMosaic::read_rect`] gives them; the map's block is `side + 2
/// shift` square, centred on the run's.
fn least_conflict(
    theirs: &(Vec<u8>, Vec<u8>, Vec<u16>),
    ours: &(Vec<u8>, Vec<u8>, Vec<u16>),
    side: usize,
    shift: usize,
    rule: &AccordRule,
    min_both: f64,
) -> f64 {
    let outer = side + 2 * shift;
    let (rm, rv, rw) = theirs;
    let (pm, pv, pw) = ours;
    let mut least = f64::INFINITY;
    let step = if shift >= 2 { 2 } else { 1 };
    for dy in (0..=2 * shift).step_by(step) {
        for dx in (0..=2 * shift).step_by(step) {
            let (mut b, mut k) = (0u32, 0u32);
            for row in 0..side {
                for col in 0..side {
                    let i = row * side + col;
                    let j = (row + dy) * outer + col + dx;
                    let (Some(&m), Some(&v), Some(&w)) = (rm.get(i), rv.get(i), rw.get(i)) else {
                        continue;
                    };
                    let (Some(&q), Some(&u), Some(&x)) = (pm.get(j), pv.get(j), pw.get(j)) else {
                        continue;
                    };
                    if v != 0 && w > 0 && u != 0 && x > 0 {
                        b += 1;
                        k += disagree(m, q, rule) as u32;
                    }
                }
            }
            if b as f64 >= min_both {
                least = least.min(k as f64 / b as f64);
            }
        }
    }
    if least.is_finite() { least } else { 0.0 }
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
                        if total > 0 {
                            let sum = pm[col] as u32 * pw[col] as u32 + m as u32 * w as u32;
                            pm[col] = ((sum + total / 2) / total).min(255) as u8;
                        } else {
                            pm[col] = m;
                        }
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
