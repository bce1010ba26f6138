//! Planar rigid transforms (SE2) and small angle helpers.
//!
//! Every pose in timtam is a [`Pose2`]: `world_from_vehicle`, `vehicle_from_camera`,
//! `mosaic_from_world`. Compose them like matrices:
//! `world_from_camera = world_from_vehicle * vehicle_from_camera`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::ops::Mul;

/// A planar rigid transform `(x, y, theta)`: rotate by `theta` (counter-clockwise), then
/// translate by `(x, y)`. Read `a_from_b` as "maps points in `b` into `a`".
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    pub const IDENTITY: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };

    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// Applies the transform to a point: `a_from_b.transform([x, y]_in_b)` is the point in `a`.
    #[inline]
    pub fn transform(&self, point: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [
            self.x + c * point[0] - s * point[1],
            self.y + s * point[0] + c * point[1],
        ]
    }

    /// [`Self::transform`] with the sine and cosine taken once, for mapping many points.
    pub fn transformer(self) -> impl Fn([f64; 2]) -> [f64; 2] + Copy {
        let (s, c) = self.theta.sin_cos();
        let (x, y) = (self.x, self.y);
        move |point| {
            [
                x + c * point[0] - s * point[1],
                y + s * point[0] + c * point[1],
            ]
        }
    }

    /// Rotates a direction (no translation).
    #[inline]
    pub fn rotate(&self, v: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [c * v[0] - s * v[1], s * v[0] + c * v[1]]
    }

    /// `b_from_a` for `a_from_b`.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: -(c * self.x + s * self.y),
            y: s * self.x - c * self.y,
            theta: -self.theta,
        }
    }

    /// The relative pose `self⁻¹ * other` (`a_from_b` given `world_from_a`, `world_from_b`).
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse() * *other
    }

    /// Same pose with theta wrapped into `(-pi, pi]`.
    pub fn normalized(&self) -> Pose2 {
        Pose2 {
            theta: wrap_angle(self.theta),
            ..*self
        }
    }

    pub fn translation(&self) -> [f64; 2] {
        [self.x, self.y]
    }

    pub fn as_array(&self) -> [f64; 3] {
        [self.x, self.y, self.theta]
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    /// Euclidean distance between the translations.
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// Serde as `[x, y, theta]`, the form reports and project files write a pose in:
/// `#[serde(with = "pose_array")]`.
pub mod pose_array {
    use super::Pose2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(pose: &Pose2, s: S) -> Result<S::Ok, S::Error> {
        pose.as_array().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Pose2, D::Error> {
        let [x, y, theta] = <[f64; 3]>::deserialize(d)?;
        Ok(Pose2 { x, y, theta })
    }

    /// The same for an optional pose (`null` when absent).
    pub mod option {
        use super::Pose2;
        use serde::{Deserialize, Deserializer, Serialize, Serializer};

        pub fn serialize<S: Serializer>(pose: &Option<Pose2>, s: S) -> Result<S::Ok, S::Error> {
            pose.map(|p| p.as_array()).serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Pose2>, D::Error> {
            Ok(Option::<[f64; 3]>::deserialize(d)?.map(|[x, y, theta]| Pose2 { x, y, theta }))
        }
    }
}

#[allow(clippy::suspicious_arithmetic_impl)] // composing rotations adds angles
impl Mul for Pose2 {
    type Output = Pose2;
    fn mul(self, rhs: Pose2) -> Pose2 {
        let [x, y] = self.transform([rhs.x, rhs.y]);
        Pose2 {
            x,
            y,
            theta: wrap_angle(self.theta + rhs.theta),
        }
    }
}

/// Wraps an angle into `(-pi, pi]`.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let mut w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w -= 2.0 * PI;
    }
    w
}

/// Smallest signed difference `a - b` of two angles, in `(-pi, pi]`.
#[inline]
pub fn angle_diff(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_inverse() {
        let world_from_vehicle = Pose2::new(10.0, 2.0, PI / 2.0);
        let vehicle_from_camera = Pose2::new(0.5, 0.0, 0.0);
        let world_from_camera = world_from_vehicle * vehicle_from_camera;
        assert!((world_from_camera.x - 10.0).abs() < 1e-12);
        assert!((world_from_camera.y - 2.5).abs() < 1e-12);
        let id = world_from_camera * world_from_camera.inverse();
        assert!(id.x.abs() < 1e-12 && id.y.abs() < 1e-12 && id.theta.abs() < 1e-12);
        let rel = world_from_vehicle.between(&world_from_camera);
        assert!((rel.x - 0.5).abs() < 1e-12 && rel.y.abs() < 1e-12);
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((angle_diff(0.1, 2.0 * PI - 0.1) - 0.2).abs() < 1e-12);
    }
}
