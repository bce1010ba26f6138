//! The planar affine map the alignment fits, `X ↦ L X + t` of positions about the
//! template's camera: composed, inverted, read as a world pose, and the size of a
//! Gauss–Newton step.

use crate::geometry::Pose2;

/// A planar affine map `X ↦ L X + t` of positions relative to the template's camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Warp {
    pub l: [[f64; 2]; 2],
    pub t: [f64; 2],
}

impl Warp {
    pub const IDENTITY: Warp = Warp {
        l: [[1.0, 0.0], [0.0, 1.0]],
        t: [0.0, 0.0],
    };

    /// A rotation by `theta` about the origin followed by the shift `(tx, ty)`.
    pub fn rigid(theta: f64, tx: f64, ty: f64) -> Warp {
        let (s, c) = theta.sin_cos();
        Warp {
            l: [[c, -s], [s, c]],
            t: [tx, ty],
        }
    }

    #[inline]
    pub(super) fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.l[0][0] * x + self.l[0][1] * y + self.t[0],
            self.l[1][0] * x + self.l[1][1] * y + self.t[1],
        )
    }

    /// `self ∘ other`: `other` first.
    pub fn then_after(&self, other: &Warp) -> Warp {
        let (a, b) = (&self.l, &other.l);
        let l = [
            [
                a[0][0] * b[0][0] + a[0][1] * b[1][0],
                a[0][0] * b[0][1] + a[0][1] * b[1][1],
            ],
            [
                a[1][0] * b[0][0] + a[1][1] * b[1][0],
                a[1][0] * b[0][1] + a[1][1] * b[1][1],
            ],
        ];
        let (tx, ty) = self.apply(other.t[0], other.t[1]);
        Warp { l, t: [tx, ty] }
    }

    pub fn inverse(&self) -> Option<Warp> {
        let l = &self.l;
        let det = l[0][0] * l[1][1] - l[0][1] * l[1][0];
        if det.abs().partial_cmp(&1e-12) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let inv = [
            [l[1][1] / det, -l[0][1] / det],
            [-l[1][0] / det, l[0][0] / det],
        ];
        let t = [
            -(inv[0][0] * self.t[0] + inv[0][1] * self.t[1]),
            -(inv[1][0] * self.t[0] + inv[1][1] * self.t[1]),
        ];
        Some(Warp { l: inv, t })
    }

    /// The rotation angle of the linear part (exact for a rigid warp).
    pub fn angle(&self) -> f64 {
        (self.l[1][0] - self.l[0][1]).atan2(self.l[0][0] + self.l[1][1])
    }

    /// The warp as a pose in the world, for a template whose camera is at `pivot`:
    /// `world ↦ pivot + W(world - pivot)`.
    pub fn in_world(&self, pivot: [f64; 2]) -> Pose2 {
        let (x, y) = self.apply(-pivot[0], -pivot[1]);
        Pose2::new(pivot[0] + x, pivot[1] + y, self.angle())
    }

    /// The rigid warp of the world pose `moved` (`world ↦ moved · world`) about `pivot`.
    pub fn of_world(moved: &Pose2, pivot: [f64; 2]) -> Warp {
        let [x, y] = moved.transform(pivot);
        Warp::rigid(moved.theta, x - pivot[0], y - pivot[1])
    }
}

/// How far a warp near the identity moves the points of a patch 2 m around the
/// template's camera, metres.
pub(super) fn delta_reach(delta: &Warp) -> f64 {
    let l = &delta.l;
    let linear = (l[0][0] - 1.0).abs() + l[0][1].abs() + l[1][0].abs() + (l[1][1] - 1.0).abs();
    delta.t[0].hypot(delta.t[1]) + 2.0 * linear
}

/// `delta` scaled by `k` towards the identity.
pub(super) fn scale_delta(delta: &Warp, k: f64) -> Warp {
    let l = &delta.l;
    Warp {
        l: [
            [1.0 + k * (l[0][0] - 1.0), k * l[0][1]],
            [k * l[1][0], 1.0 + k * (l[1][1] - 1.0)],
        ],
        t: [k * delta.t[0], k * delta.t[1]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warps_compose_and_invert() {
        let a = Warp::rigid(0.1, 0.3, -0.2);
        let b = Warp {
            l: [[1.01, 0.02], [-0.01, 0.99]],
            t: [0.05, 0.07],
        };
        let ab = a.then_after(&b);
        let (x, y) = (0.7, -1.3);
        let (bx, by) = b.apply(x, y);
        let (e, f) = a.apply(bx, by);
        let (g, h) = ab.apply(x, y);
        assert!((e - g).abs() < 1e-12 && (f - h).abs() < 1e-12);
        let back = ab.then_after(&ab.inverse().unwrap());
        for (row, expected) in back.l.iter().zip([[1.0, 0.0], [0.0, 1.0]]) {
            for (v, w) in row.iter().zip(expected) {
                assert!((v - w).abs() < 1e-12);
            }
        }
        assert!(back.t[0].abs() < 1e-12 && back.t[1].abs() < 1e-12);
        // As a world pose about a pivot, and back.
        let pivot = [1000.0, -20.0];
        let pose = a.in_world(pivot);
        let again = Warp::of_world(&pose, pivot);
        assert!((again.t[0] - a.t[0]).abs() < 1e-9 && (again.angle() - 0.1).abs() < 1e-12);
        let [wx, wy] = pose.transform([pivot[0] + x, pivot[1] + y]);
        let (rx, ry) = a.apply(x, y);
        assert!((wx - pivot[0] - rx).abs() < 1e-9 && (wy - pivot[1] - ry).abs() < 1e-9);
    }
}
