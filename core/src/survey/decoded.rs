//! A survey's frames decoded once and shared: the flat field, the registrations and
//! the mosaic of one build each ask for a frame's image, and only the first decodes it.
//! An image is known by its content (the file's bytes hashed), not its path or time, so
//! a frame changed on disk is decoded again; what is held stays under a budget.

use crate::imageio::GrayImage;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Decoded images held at most, bytes: the frames of a survey of about 80 m (200 frames
/// of 640 × 480).
/// Past it the images first decoded are kept and the later ones are decoded at each
/// use (a build reads the frames in time order for each of its stages, so the first
/// ones stay useful to every stage).
pub const BUDGET_BYTES: usize = 128 << 20;

/// The decoded frames, by image path, each with the hash of the bytes it was decoded
/// from (XXH3, 128 bits: it tells a changed file, no adversary is involved). Clones
/// share it.
#[derive(Clone, Default)]
pub struct DecodedFrames {
    inner: Arc<Mutex<Held>>,
}

#[derive(Default)]
struct Held {
    by_path: HashMap<PathBuf, (u128, Arc<GrayImage>)>,
    bytes: usize,
}

fn bytes_of(image: &GrayImage) -> usize {
    image.data.len() * size_of::<u16>()
}

impl std::fmt::Debug for DecodedFrames {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (n, bytes) = self
            .inner
            .lock()
            .map(|h| (h.by_path.len(), h.bytes))
            .unwrap_or_default();
        write!(f, "DecodedFrames({n} images, {bytes} bytes)")
    }
}

impl DecodedFrames {
    /// The image at `path` as grey levels: the one decoded before if the file's bytes
    /// are the same, else decoded now (and held while the budget allows). The error
    /// says why it could not be read.
    pub fn get(&self, path: &Path) -> Result<Arc<GrayImage>, String> {
        let bytes = std::fs::read(path)
            .map_err(|e| format!("image {} cannot be read: {e}", path.display()))?;
        let hash = xxhash_rust::xxh3::xxh3_128(&bytes);
        if let Ok(held) = self.inner.lock()
            && let Some((h, image)) = held.by_path.get(path)
            && *h == hash
        {
            return Ok(image.clone());
        }
        let image = Arc::new(crate::imageio::decode_gray(&bytes, path)?);
        self.hold(path, hash, &image);
        Ok(image)
    }

    /// The hash of the file at `path` (as [`DecodedFrames::get`] knows an image by),
    /// `None` where it cannot be read; the image is decoded and held too while the
    /// budget has room, so that the stages after find it decoded.
    pub fn content_hash(&self, path: &Path) -> Option<u128> {
        let bytes = std::fs::read(path).ok()?;
        let hash = xxhash_rust::xxh3::xxh3_128(&bytes);
        let wanted = self.inner.lock().is_ok_and(|held| {
            held.bytes < BUDGET_BYTES && held.by_path.get(path).is_none_or(|(h, _)| *h != hash)
        });
        // An image that cannot be decoded says so where a stage asks for it.
        if wanted && let Ok(image) = crate::imageio::decode_gray(&bytes, path) {
            self.hold(path, hash, &Arc::new(image));
        }
        Some(hash)
    }

    /// Holds `image`, decoded from bytes hashed `hash`, where the budget allows.
    fn hold(&self, path: &Path, hash: u128, image: &Arc<GrayImage>) {
        if let Ok(mut held) = self.inner.lock() {
            let size = bytes_of(image);
            let before = held.by_path.get(path).map_or(0, |(_, old)| bytes_of(old));
            if held.bytes - before + size <= BUDGET_BYTES {
                held.bytes = held.bytes - before + size;
                held.by_path
                    .insert(path.to_path_buf(), (hash, image.clone()));
            } else if before > 0 {
                // Changed on disk and no room for the new one: the old one is no use.
                held.by_path.remove(path);
                held.bytes -= before;
            }
        }
    }

    /// How many images are held.
    pub fn len(&self) -> usize {
        self.inner.lock().map_or(0, |h| h.by_path.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Lets every held image go.
    pub fn clear(&self) {
        if let Ok(mut held) = self.inner.lock() {
            held.by_path.clear();
            held.bytes = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_is_decoded_once_and_again_when_its_bytes_change() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.png");
        let write = |v: u8| {
            let pixels: Vec<u8> = (0..64u32).map(|i| (i as u8).wrapping_mul(v)).collect();
            crate::imageio::save_png_u8(&path, 8, 8, &pixels).unwrap();
        };
        write(3);
        let frames = DecodedFrames::default();
        let a = frames.get(&path).unwrap();
        let b = frames.clone().get(&path).unwrap();
        // Shared, not decoded twice.
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(frames.len(), 1);
        write(5);
        let c = frames.get(&path).unwrap();
        assert!(!Arc::ptr_eq(&a, &c));
        assert_eq!(*c, crate::imageio::load_gray(&path).unwrap());
        assert_ne!(*a, *c);
        assert_eq!(frames.len(), 1);
        // A missing or broken file names itself.
        std::fs::write(&path, b"not a png").unwrap();
        let e = frames.get(&path).unwrap_err();
        assert!(e.contains("f.png") && e.contains("decoded"), "{e}");
        let e = frames.get(&dir.path().join("gone.png")).unwrap_err();
        assert!(e.contains("gone.png") && e.contains("read"), "{e}");
        frames.clear();
        assert!(frames.is_empty());
    }

    #[test]
    fn a_content_hash_holds_the_image_it_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.png");
        let pixels: Vec<u8> = (0..64u32).map(|i| (i as u8).wrapping_mul(7)).collect();
        crate::imageio::save_png_u8(&path, 8, 8, &pixels).unwrap();
        let frames = DecodedFrames::default();
        let hash = frames.content_hash(&path).unwrap();
        assert_eq!(frames.len(), 1);
        assert_eq!(
            hash,
            xxhash_rust::xxh3::xxh3_128(&std::fs::read(&path).unwrap())
        );
        // The image asked for after is the one held, not decoded again.
        let a = frames.get(&path).unwrap();
        assert_eq!(frames.content_hash(&path), Some(hash));
        assert!(Arc::ptr_eq(&a, &frames.get(&path).unwrap()));
        // A file that is not an image still has a hash (its registrations fail when
        // the image is asked for); a missing one has none.
        std::fs::write(&path, b"not a png").unwrap();
        assert!(frames.content_hash(&path).is_some_and(|h| h != hash));
        assert!(frames.get(&path).is_err());
        assert_eq!(frames.content_hash(&dir.path().join("gone.png")), None);
    }
}
