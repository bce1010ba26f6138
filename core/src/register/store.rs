//! Registrations remembered between builds (spec §4.2, v3). A pair's registration
//! depends only on its two images, their cameras (and flat fields), the masks that
//! reach them, the seed between them and the parameters; its outcome is kept under the
//! SHA-256 of those (the images by content, not by name or time), in memory for the
//! studio's re-solves and beside the map in [`FILE_NAME`]. A rebuild registers only the
//! pairs whose key is new, and a remembered outcome is the fresh one, bit for bit.
//!
//! The file is binary, little-endian: [`MAGIC`], the entry count (u64), the entries,
//! and the SHA-256 of everything before it. A file that is not whole, not ours or of
//! another version is refused as a whole ([`StoreError`]) and the build registers afresh.

use super::{DepthStep, Registered};
use crate::geometry::Pose2;
use sha2::{Digest, Sha256};
use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The file a map keeps its registrations in, named by `registrations` in `map.json`.
pub const FILE_NAME: &str = crate::map::REGISTRATIONS_FILE;
/// The file's first bytes: its format and version.
pub const MAGIC: &[u8; 24] = b"timtam-registrations/1\n\0";
/// Part of every key: a registration computed by another version of the engine is not
/// this one's.
const ENGINE: &str = concat!("timtam ", env!("CARGO_PKG_VERSION"), " direct/2");

/// A pair's key: the SHA-256 of everything its registration reads.
pub type Key = [u8; 32];

/// What a registration gave: an edge's measurement, or why there is none.
pub type Outcome = Result<Registered, String>;

/// Why a registrations file was not taken.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: cannot be read: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a timtam registrations file of this version")]
    Foreign { path: String },
    #[error("{path}: damaged ({what}); its registrations are not trusted")]
    Corrupt { path: String, what: &'static str },
}

/// Registrations by key, with what was taken from them and what was added.
#[derive(Debug, Default)]
pub struct RegistrationStore {
    entries: Mutex<HashMap<Key, Outcome>>,
    /// Keys read or written since the store was made: what [`Self::save`] keeps.
    used: Mutex<HashSet<Key>>,
    hits: AtomicUsize,
    misses: AtomicUsize,
}

impl RegistrationStore {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    /// The registrations saved at `path`; the error says why none are taken (the
    /// caller warns and registers afresh).
    pub fn load(path: &Path) -> Result<Self, StoreError> {
        let bytes = std::fs::read(path).map_err(|source| StoreError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let entries = decode(&bytes).map_err(|what| match what {
            None => StoreError::Foreign {
                path: path.display().to_string(),
            },
            Some(what) => StoreError::Corrupt {
                path: path.display().to_string(),
                what,
            },
        })?;
        Ok(Self {
            entries: Mutex::new(entries),
            ..Self::default()
        })
    }

    /// Writes the registrations used since the store was made (the last build's) to
    /// `path`, atomically.
    pub fn save(&self, path: &Path) -> crate::error::Result<()> {
        crate::io::write_atomic(path, &self.encode_used())
    }

    /// The file's bytes of the registrations used since the store was made.
    pub fn encode_used(&self) -> Vec<u8> {
        let (Ok(entries), Ok(used)) = (self.entries.lock(), self.used.lock()) else {
            return encode(&[]);
        };
        let mut kept: Vec<(&Key, &Outcome)> =
            entries.iter().filter(|(k, _)| used.contains(*k)).collect();
        kept.sort_by(|a, b| a.0.cmp(b.0));
        encode(&kept)
    }

    /// Registrations taken from the store instead of computed, since it was made.
    pub fn hits(&self) -> usize {
        self.hits.load(Ordering::Relaxed)
    }

    /// Registrations computed (not in the store), since it was made.
    pub fn misses(&self) -> usize {
        self.misses.load(Ordering::Relaxed)
    }

    /// How many registrations the store holds.
    pub fn len(&self) -> usize {
        self.entries.lock().map_or(0, |e| e.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The outcome remembered under `key`, counted as a hit.
    pub(super) fn get(&self, key: &Key) -> Option<Outcome> {
        let found = self.entries.lock().ok()?.get(key).cloned();
        if found.is_some() {
            self.hits.fetch_add(1, Ordering::Relaxed);
            if let Ok(mut used) = self.used.lock() {
                used.insert(*key);
            }
        }
        found
    }

    /// Remembers a computed outcome, counted as a miss.
    pub(super) fn insert(&self, key: Key, outcome: Outcome) {
        self.misses.fetch_add(1, Ordering::Relaxed);
        if let (Ok(mut entries), Ok(mut used)) = (self.entries.lock(), self.used.lock()) {
            entries.insert(key, outcome);
            used.insert(key);
        }
    }
}

/// The registrations the map in `dir` remembers (its `map.json`'s `registrations`), for
/// a rebuild into that folder: an empty store where there is no map or it names none,
/// and with a warning where the file named is missing, damaged or foreign.
pub fn beside_map(dir: &Path) -> (RegistrationStore, Option<crate::error::Warning>) {
    let manifest = dir.join("map.json");
    let Some(name) = std::fs::read_to_string(&manifest)
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .and_then(|v| v.get("registrations")?.as_str().map(str::to_string))
    else {
        return (RegistrationStore::new(), None);
    };
    let warn = |message: String| {
        Some(crate::error::Warning {
            location: manifest.display().to_string(),
            message,
        })
    };
    if crate::io::contained(&name).is_err() {
        return (
            RegistrationStore::new(),
            warn(format!(
                "`registrations` names `{name}`, outside the map folder: every pair is registered afresh"
            )),
        );
    }
    match RegistrationStore::load(&dir.join(&name)) {
        Ok(store) => (store, None),
        Err(e) => (
            RegistrationStore::new(),
            warn(format!("{e}: every pair is registered afresh")),
        ),
    }
}

/// Hashes the parts of a key, each length-prefixed so that no two lists of parts give
/// the same bytes.
pub(super) struct KeyHasher(Sha256);

impl KeyHasher {
    pub(super) fn new(kind: &str) -> Self {
        let mut h = Self(Sha256::new());
        h.part(ENGINE.as_bytes());
        h.part(kind.as_bytes());
        h
    }

    pub(super) fn part(&mut self, bytes: &[u8]) -> &mut Self {
        self.0.update((bytes.len() as u64).to_le_bytes());
        self.0.update(bytes);
        self
    }

    pub(super) fn pose(&mut self, p: &Pose2) -> &mut Self {
        let mut b = [0u8; 24];
        for (chunk, v) in b.chunks_exact_mut(8).zip([p.x, p.y, p.theta]) {
            chunk.copy_from_slice(&v.to_bits().to_le_bytes());
        }
        self.part(&b)
    }

    pub(super) fn finish(self) -> Key {
        self.0.finalize().into()
    }
}

/// An image file's content hash ([`crate::survey::decoded::DecodedFrames::content_hash`],
/// XXH3-128) as a part of a key.
pub(super) fn content_key(hash: u128) -> Key {
    let mut key = [0u8; 32];
    key[..16].copy_from_slice(&hash.to_le_bytes());
    key
}

const REGISTERED: u8 = 1;
const FAILED: u8 = 0;
/// The fewest bytes an entry takes (a failure with an empty reason).
const MIN_ENTRY: usize = 32 + 1 + 4;
/// The longest reason kept.
const MAX_REASON: usize = 4096;

fn encode(entries: &[(&Key, &Outcome)]) -> Vec<u8> {
    let mut out = Vec::with_capacity(40 + entries.len() * 160);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(entries.len() as u64).to_le_bytes());
    let f = |out: &mut Vec<u8>, v: f64| out.extend_from_slice(&v.to_bits().to_le_bytes());
    for (key, outcome) in entries {
        out.extend_from_slice(&key[..]);
        match outcome {
            Ok(r) => {
                out.push(REGISTERED);
                for v in [
                    r.from_from_to.x,
                    r.from_from_to.y,
                    r.from_from_to.theta,
                    r.sigma_m,
                    r.sigma_across_m,
                    r.sigma_rad,
                    r.confidence,
                    r.score,
                    r.fit_sigma[0],
                    r.fit_sigma[1],
                    r.fit_sigma[2],
                ] {
                    f(&mut out, v);
                }
                out.push(u8::from(r.searched));
                match r.depth_step {
                    Some(d) => {
                        out.push(1);
                        f(&mut out, d.metres);
                        f(&mut out, d.sigma_m);
                    }
                    None => out.push(0),
                }
            }
            Err(reason) => {
                out.push(FAILED);
                let mut end = reason.len().min(MAX_REASON);
                while !reason.is_char_boundary(end) {
                    end -= 1;
                }
                out.extend_from_slice(&(end as u32).to_le_bytes());
                out.extend_from_slice(&reason.as_bytes()[..end]);
            }
        }
    }
    let sum: [u8; 32] = Sha256::digest(&out).into();
    out.extend_from_slice(&sum);
    out
}

/// The entries of a file's bytes; `Err(None)` where it is not ours, `Err(Some(what))`
/// where it is damaged.
fn decode(bytes: &[u8]) -> Result<HashMap<Key, Outcome>, Option<&'static str>> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(None);
    }
    if bytes.len() < MAGIC.len() + 8 + 32 {
        return Err(Some("too short"));
    }
    let (body, sum) = bytes.split_at(bytes.len() - 32);
    if Sha256::digest(body)[..] != sum[..] {
        return Err(Some("checksum"));
    }
    let mut r = Reader {
        bytes: body,
        at: MAGIC.len(),
    };
    let count = r.u64()? as usize;
    // Bounds first: no allocation a damaged count could make huge.
    if count > (body.len() - r.at) / MIN_ENTRY {
        return Err(Some("entry count"));
    }
    let mut entries = HashMap::with_capacity(count);
    for _ in 0..count {
        let key: Key = r
            .take(32)?
            .try_into()
            .map_err(|_| Some("truncated entry"))?;
        let outcome = match r.u8()? {
            REGISTERED => {
                let mut v = [0f64; 11];
                for x in &mut v {
                    *x = r.f64()?;
                }
                let searched = r.u8()? != 0;
                let depth_step = match r.u8()? {
                    0 => None,
                    1 => Some(DepthStep {
                        metres: r.f64()?,
                        sigma_m: r.f64()?,
                    }),
                    _ => return Err(Some("depth step tag")),
                };
                Ok(Registered {
                    from_from_to: Pose2::new(v[0], v[1], v[2]),
                    sigma_m: v[3],
                    sigma_across_m: v[4],
                    sigma_rad: v[5],
                    confidence: v[6],
                    score: v[7],
                    fit_sigma: [v[8], v[9], v[10]],
                    searched,
                    depth_step,
                })
            }
            FAILED => {
                let n = r.u32()? as usize;
                if n > MAX_REASON {
                    return Err(Some("reason length"));
                }
                let text = std::str::from_utf8(r.take(n)?).map_err(|_| Some("reason text"))?;
                Err(text.to_string())
            }
            _ => return Err(Some("entry tag")),
        };
        entries.insert(key, outcome);
    }
    if r.at != body.len() {
        return Err(Some("trailing bytes"));
    }
    Ok(entries)
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], Option<&'static str>> {
        let end = self.at.checked_add(n).ok_or(Some("truncated entry"))?;
        let out = self
            .bytes
            .get(self.at..end)
            .ok_or(Some("truncated entry"))?;
        self.at = end;
        Ok(out)
    }

    fn u8(&mut self) -> Result<u8, Option<&'static str>> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, Option<&'static str>> {
        let b: [u8; 4] = self.take(4)?.try_into().map_err(|_| Some("truncated"))?;
        Ok(u32::from_le_bytes(b))
    }

    fn u64(&mut self) -> Result<u64, Option<&'static str>> {
        let b: [u8; 8] = self.take(8)?.try_into().map_err(|_| Some("truncated"))?;
        Ok(u64::from_le_bytes(b))
    }

    fn f64(&mut self) -> Result<f64, Option<&'static str>> {
        Ok(f64::from_bits(self.u64()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(k: u8) -> (Key, Outcome) {
        let key = [k; 32];
        if k.is_multiple_of(2) {
            (key, Err(format!("ambiguous: {k}")))
        } else {
            (
                key,
                Ok(Registered {
                    from_from_to: Pose2::new(0.25 + k as f64 * 1e-9, -1e-4, 3e-4),
                    sigma_m: 2e-4,
                    sigma_across_m: 1e-4,
                    sigma_rad: 1e-4,
                    confidence: 0.71,
                    score: 3.25,
                    depth_step: k.is_multiple_of(3).then_some(DepthStep {
                        metres: -0.01,
                        sigma_m: 0.002,
                    }),
                    searched: k.is_multiple_of(5),
                    fit_sigma: [1e-4, 2e-5, 3e-5],
                }),
            )
        }
    }

    #[test]
    fn a_saved_store_loads_bit_for_bit_and_a_damaged_one_is_refused() {
        let store = RegistrationStore::new();
        for k in 0..7 {
            let (key, o) = outcome(k);
            store.insert(key, o);
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        store.save(&path).unwrap();
        let loaded = RegistrationStore::load(&path).unwrap();
        assert_eq!(loaded.len(), 7);
        for k in 0..7 {
            let (key, o) = outcome(k);
            assert_eq!(loaded.get(&key), Some(o));
        }
        assert_eq!((loaded.hits(), loaded.misses()), (7, 0));
        // Only what was used is saved again.
        let again = RegistrationStore::load(&path).unwrap();
        again.get(&outcome(3).0);
        again.save(&path).unwrap();
        assert_eq!(RegistrationStore::load(&path).unwrap().len(), 1);
        // Every damaged byte, a truncation and a foreign file are refused.
        store.save(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for at in [30, 40, bytes.len() / 2, bytes.len() - 1] {
            let mut b = bytes.clone();
            b[at] ^= 0x10;
            std::fs::write(&path, &b).unwrap();
            assert!(
                matches!(
                    RegistrationStore::load(&path),
                    Err(StoreError::Corrupt { .. })
                ),
                "byte {at}"
            );
        }
        std::fs::write(&path, &bytes[..bytes.len() - 9]).unwrap();
        assert!(RegistrationStore::load(&path).is_err());
        std::fs::write(&path, b"{\"format\": \"something else\"}").unwrap();
        let err = RegistrationStore::load(&path).unwrap_err();
        assert!(matches!(err, StoreError::Foreign { .. }), "{err}");
        assert!(err.to_string().contains(FILE_NAME), "{err}");
    }

    #[test]
    fn a_huge_entry_count_is_refused_before_anything_is_allocated() {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        let sum: [u8; 32] = Sha256::digest(&b).into();
        b.extend_from_slice(&sum);
        assert_eq!(decode(&b).unwrap_err(), Some("entry count"));
    }
}
