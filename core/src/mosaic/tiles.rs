//! Tile storage for a level's layers: square tiles in a map, least recently used tiles
//! written to a spill folder and read back on demand, so memory stays bounded whatever
//! the tunnel's length.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::path::PathBuf;

/// One tile of the three layers, `tile_px²` pixels each, row-major.
///
/// A new tile's layers are the allocator's zeroed pages, mapped lazily. The
/// accordance rule reads a pixel before writing it, and a first read of such a page
/// maps the shared zero page, which the following write must copy and flush from
/// every core's TLB. Rows never written are therefore tracked and written with zeros
/// before their first use, so each page costs one fault, while the tunnel's untouched
/// rows take no memory.
#[derive(Clone, Debug)]
pub struct Tile {
    m: Vec<u8>,
    v: Vec<u8>,
    w: Vec<u16>,
    tile_px: usize,
    /// One bit per row: set while the row has never been written.
    untouched_rows: Vec<u64>,
    last_used: u64,
}

impl PartialEq for Tile {
    fn eq(&self, other: &Self) -> bool {
        (&self.m, &self.v, &self.w, self.tile_px) == (&other.m, &other.v, &other.w, other.tile_px)
    }
}

impl Tile {
    fn new(tile_px: usize) -> Self {
        let n = tile_px * tile_px;
        let mut untouched_rows = vec![u64::MAX; tile_px.div_ceil(64)];
        if let Some(last) = untouched_rows.last_mut()
            && !tile_px.is_multiple_of(64)
        {
            *last = (1u64 << (tile_px % 64)) - 1;
        }
        Self {
            m: vec![0; n],
            v: vec![0; n],
            w: vec![0; n],
            tile_px,
            untouched_rows,
            last_used: 0,
        }
    }

    /// The layers `(M, V, W)`, row-major.
    pub fn layers(&self) -> (&[u8], &[u8], &[u16]) {
        (&self.m, &self.v, &self.w)
    }

    /// Row `row` of the layers from column `c0`, `len` pixels, for reading and
    /// writing; `None` outside the tile.
    #[inline]
    pub fn row_mut(
        &mut self,
        row: usize,
        c0: usize,
        len: usize,
    ) -> Option<(&mut [u8], &mut [u8], &mut [u16])> {
        let tp = self.tile_px;
        if row >= tp || c0.checked_add(len).is_none_or(|end| end > tp) {
            return None;
        }
        let (word, bit) = (row / 64, 1u64 << (row % 64));
        let start = row * tp;
        if let Some(flags) = self.untouched_rows.get_mut(word)
            && *flags & bit != 0
        {
            *flags &= !bit;
            // Zeros written over zeros: the row was never written.
            self.m[start..start + tp].fill(0);
            self.v[start..start + tp].fill(0);
            self.w[start..start + tp].fill(0);
        }
        let (a, b) = (start + c0, start + c0 + len);
        Some((&mut self.m[a..b], &mut self.v[a..b], &mut self.w[a..b]))
    }

    /// All the layers for writing.
    pub fn layers_mut(&mut self) -> (&mut [u8], &mut [u8], &mut [u16]) {
        self.untouched_rows.fill(0);
        (&mut self.m, &mut self.v, &mut self.w)
    }
}

/// The tiles of one level.
pub struct TileStore {
    pub tile_px: u32,
    resident: HashMap<(i64, i64), Tile>,
    spilled: HashMap<(i64, i64), PathBuf>,
    max_resident: usize,
    spill_dir: Option<PathBuf>,
    clock: u64,
    peak_resident: usize,
}

impl TileStore {
    /// A store that keeps at most `max_resident` tiles in memory and spills to a fresh
    /// folder under the system temporary directory beyond that.
    pub fn new(tile_px: u32, max_resident: usize) -> Self {
        let mut store = Self::in_memory(tile_px, max_resident);
        let unique = format!(
            "timtam-tiles-{}-{}",
            std::process::id(),
            SPILL_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        );
        store.spill_dir = Some(std::env::temp_dir().join(unique));
        store
    }

    /// A store that never spills (tests, small maps).
    pub fn in_memory(tile_px: u32, max_resident: usize) -> Self {
        Self {
            tile_px,
            resident: HashMap::new(),
            spilled: HashMap::new(),
            max_resident,
            spill_dir: None,
            clock: 0,
            peak_resident: 0,
        }
    }

    /// The tile at `key`, created empty if it never existed.
    pub fn get_mut(&mut self, key: (i64, i64)) -> std::io::Result<&mut Tile> {
        self.clock += 1;
        let clock = self.clock;
        if !self.resident.contains_key(&key) {
            let tile = match self.spilled.remove(&key) {
                Some(path) => read_tile(&path, self.tile_px as usize)?,
                None => Tile::new(self.tile_px as usize),
            };
            self.resident.insert(key, tile);
            self.peak_resident = self.peak_resident.max(self.resident.len());
        }
        let tile = self
            .resident
            .get_mut(&key)
            .ok_or_else(|| std::io::Error::other("tile vanished"))?;
        tile.last_used = clock;
        Ok(tile)
    }

    /// Removes the tile at `key` (created empty if it never existed) for exclusive
    /// work on it; give it back with [`TileStore::put`].
    pub fn take(&mut self, key: (i64, i64)) -> std::io::Result<Tile> {
        self.get_mut(key)?;
        self.resident
            .remove(&key)
            .ok_or_else(|| std::io::Error::other("tile vanished"))
    }

    /// Returns a tile taken with [`TileStore::take`].
    pub fn put(&mut self, key: (i64, i64), tile: Tile) {
        self.resident.insert(key, tile);
    }

    /// The tile at `key` if it exists (loaded from the spill folder if needed).
    pub fn get(&mut self, key: (i64, i64)) -> std::io::Result<Option<&Tile>> {
        if !self.resident.contains_key(&key) && !self.spilled.contains_key(&key) {
            return Ok(None);
        }
        self.get_mut(key).map(|t| Some(&*t))
    }

    /// Spills least recently used tiles while more than the allowed number are resident.
    pub fn after_frame(&mut self) -> std::io::Result<()> {
        let Some(dir) = self.spill_dir.clone() else {
            return Ok(());
        };
        if self.resident.len() <= self.max_resident {
            return Ok(());
        }
        std::fs::create_dir_all(&dir)?;
        let mut by_age: Vec<((i64, i64), u64)> = self
            .resident
            .iter()
            .map(|(k, t)| (*k, t.last_used))
            .collect();
        by_age.sort_by_key(|(_, t)| *t);
        let excess = self.resident.len() - self.max_resident * 3 / 4;
        for (key, _) in by_age.into_iter().take(excess) {
            if let Some(tile) = self.resident.remove(&key) {
                let path = dir.join(format!("{}_{}.tile", key.0, key.1));
                write_tile(&path, &tile)?;
                self.spilled.insert(key, path);
            }
        }
        Ok(())
    }

    /// Keys of every tile, resident or spilled, sorted by (row, column).
    pub fn keys(&self) -> Vec<(i64, i64)> {
        let mut keys: Vec<(i64, i64)> = self
            .resident
            .keys()
            .chain(self.spilled.keys())
            .copied()
            .collect();
        keys.sort_by_key(|&(tx, ty)| (ty, tx));
        keys
    }

    /// Most tiles ever resident at once.
    pub fn peak_resident(&self) -> usize {
        self.peak_resident
    }

    pub fn spilled_count(&self) -> usize {
        self.spilled.len()
    }
}

static SPILL_COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl Drop for TileStore {
    fn drop(&mut self) {
        if let Some(dir) = &self.spill_dir {
            // Spill files are scratch data of this store only.
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn write_tile(path: &std::path::Path, tile: &Tile) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(&tile.m)?;
    f.write_all(&tile.v)?;
    for w in &tile.w {
        f.write_all(&w.to_le_bytes())?;
    }
    f.flush()
}

fn read_tile(path: &std::path::Path, tile_px: usize) -> std::io::Result<Tile> {
    let n = tile_px * tile_px;
    let mut bytes = Vec::with_capacity(n * 4);
    std::fs::File::open(path)?.read_to_end(&mut bytes)?;
    if bytes.len() != n * 4 {
        return Err(std::io::Error::other(format!(
            "spilled tile {} is truncated",
            path.display()
        )));
    }
    let mut tile = Tile::new(tile_px);
    let (m, v, w) = tile.layers_mut();
    m.copy_from_slice(&bytes[..n]);
    v.copy_from_slice(&bytes[n..2 * n]);
    for (i, w) in w.iter_mut().enumerate() {
        *w = u16::from_le_bytes([bytes[2 * n + 2 * i], bytes[2 * n + 2 * i + 1]]);
    }
    Ok(tile)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spilled_tiles_come_back_intact() {
        let mut store = TileStore::new(16, 16);
        for k in 0..40i64 {
            let (m, v, w) = store.get_mut((k, -k)).unwrap().layers_mut();
            m[3] = k as u8;
            v[3] = 1;
            w[3] = 1000 + k as u16;
            store.after_frame().unwrap();
        }
        assert!(store.spilled_count() > 0);
        assert!(store.peak_resident() <= 17);
        for k in 0..40i64 {
            let t = store.get((k, -k)).unwrap().expect("exists");
            let (m, v, w) = t.layers();
            assert_eq!((m[3], v[3], w[3]), (k as u8, 1, 1000 + k as u16));
        }
        assert!(store.get((99, 99)).unwrap().is_none());
    }

    #[test]
    fn rows_keep_what_was_written_through_every_accessor() {
        // 70 rows: the untouched-row flags span two words, the second partly used.
        let mut tile = Tile::new(70);
        for row in [0, 63, 64, 69] {
            let (m, v, w) = tile.row_mut(row, 5, 10).expect("inside");
            assert!(m.iter().chain(v.iter()).all(|&x| x == 0) && w.iter().all(|&x| x == 0));
            m[0] = 7;
            v[0] = 1;
            w[9] = 300;
            // A second use of the row sees what the first wrote.
            let (m, v, w) = tile.row_mut(row, 0, 70).expect("inside");
            assert_eq!((m[5], v[5], w[14]), (7, 1, 300));
        }
        assert!(tile.row_mut(70, 0, 1).is_none());
        assert!(tile.row_mut(3, 60, 11).is_none());
        // Written through `layers_mut`, a row is not cleared by its first `row_mut`.
        tile.layers_mut().0[70 * 10 + 2] = 9;
        assert_eq!(tile.row_mut(10, 2, 1).expect("inside").0[0], 9);
        let (m, _, w) = tile.layers();
        assert_eq!(
            (m[70 * 64 + 5], w[70 * 69 + 14], m[70 * 10 + 2]),
            (7, 300, 9)
        );
        assert_eq!(m.iter().filter(|&&x| x != 0).count(), 5);
    }
}
