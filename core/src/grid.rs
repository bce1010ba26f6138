//! The mosaic's pixel grid: rectangles of pixels in a level's global grid
//! ([`PixelRect`]), pixel centres in world coordinates, and the rectangle a box seen by
//! a camera covers. Preprocessing, the mosaic, the refinement and the map folder all
//! place pixels with these.

use crate::geometry::Pose2;

/// A rectangle of mosaic pixels in a level's global pixel grid: column `c0..c0+width`,
/// row `q0..q0+height`. Pixel `(c, q)` has its centre at world
/// `((c + 0.5) r, -(q + 0.5) r)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelRect {
    pub c0: i64,
    pub q0: i64,
    pub width: u32,
    pub height: u32,
}

impl PixelRect {
    pub fn is_empty(&self) -> bool {
        self.width == 0 || self.height == 0
    }

    /// Keys `(tx, ty)` of the `tile_px`-square tiles the rectangle touches, row by row.
    pub fn tile_keys(&self, tile_px: i64) -> Vec<(i64, i64)> {
        if self.is_empty() || tile_px <= 0 {
            return Vec::new();
        }
        let (c1, q1) = (self.c0 + self.width as i64, self.q0 + self.height as i64);
        let mut keys = Vec::new();
        for ty in self.q0.div_euclid(tile_px)..=(q1 - 1).div_euclid(tile_px) {
            for tx in self.c0.div_euclid(tile_px)..=(c1 - 1).div_euclid(tile_px) {
                keys.push((tx, ty));
            }
        }
        keys
    }

    /// The pixels in both (empty where they do not meet).
    pub fn intersect(&self, other: &PixelRect) -> PixelRect {
        let c0 = self.c0.max(other.c0);
        let q0 = self.q0.max(other.q0);
        let c1 = (self.c0 + self.width as i64).min(other.c0 + other.width as i64);
        let q1 = (self.q0 + self.height as i64).min(other.q0 + other.height as i64);
        PixelRect {
            c0,
            q0,
            width: (c1 - c0).max(0) as u32,
            height: (q1 - q0).max(0) as u32,
        }
    }

    pub fn union(&self, other: &PixelRect) -> PixelRect {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        let c0 = self.c0.min(other.c0);
        let q0 = self.q0.min(other.q0);
        let c1 = (self.c0 + self.width as i64).max(other.c0 + other.width as i64);
        let q1 = (self.q0 + self.height as i64).max(other.q0 + other.height as i64);
        PixelRect {
            c0,
            q0,
            width: (c1 - c0) as u32,
            height: (q1 - q0) as u32,
        }
    }
}

/// World position of a mosaic pixel centre.
#[inline]
pub fn pixel_centre_in_world(c: i64, q: i64, resolution_m: f64) -> [f64; 2] {
    [
        (c as f64 + 0.5) * resolution_m,
        -(q as f64 + 0.5) * resolution_m,
    ]
}

/// The mosaic-pixel rectangle covering a box `[x_min, y_min, x_max, y_max]` given in
/// camera axes, for a camera at `world_from_camera`.
pub fn box_rect(
    box_in_camera: [f64; 4],
    world_from_camera: &Pose2,
    resolution_m: f64,
) -> PixelRect {
    let [x0, y0, x1, y1] = box_in_camera;
    let mut lo = [f64::MAX; 2];
    let mut hi = [f64::MIN; 2];
    for corner in [[x0, y0], [x1, y0], [x0, y1], [x1, y1]] {
        let p = world_from_camera.transform(corner);
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    // Casts saturate (NaN gives 0), and the differences are taken without overflow:
    // a non-finite or absurd pose gives an empty or clamped rectangle, never a panic.
    let c0 = (lo[0] / resolution_m).floor() as i64;
    let c1 = (hi[0] / resolution_m).ceil() as i64;
    let q0 = (-hi[1] / resolution_m).floor() as i64;
    let q1 = (-lo[1] / resolution_m).ceil() as i64;
    let span = |a: i64, b: i64| b.saturating_sub(a).clamp(0, u32::MAX as i64) as u32;
    PixelRect {
        c0,
        q0,
        width: span(c0, c1),
        height: span(q0, q1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_at_a_non_finite_or_absurd_pose_is_empty() {
        let b = [-1.0, -0.5, 1.0, 0.5];
        let r = box_rect(b, &Pose2::new(2.0, 3.0, 0.0), 0.01);
        assert_eq!((r.width, r.height), (200, 100));
        for pose in [
            Pose2::new(f64::NAN, 0.0, 0.0),
            Pose2::new(f64::INFINITY, 0.0, 0.0),
            Pose2::new(0.0, f64::NEG_INFINITY, 0.3),
            Pose2::new(1e300, -1e300, 0.0),
            Pose2::new(0.0, 0.0, f64::NAN),
        ] {
            let r = box_rect(b, &pose, 0.01);
            // Nothing to warp there: an empty rectangle, not a panic or a huge one.
            assert!(r.is_empty(), "{pose:?}: {r:?}");
        }
    }
}
