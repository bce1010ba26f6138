//! Camera models: OpenCV's pinhole with radial-tangential distortion and OpenCV's
//! equidistant fisheye, plus the mapping between image pixels and the ceiling plane.
//!
//! Formulas and sign conventions are OpenCV's (`cv::projectPoints`,
//! `cv::fisheye::projectPoints`), so calibration numbers can be pasted in unchanged.
//! Image axes follow the timtam convention: `u` (column) along the mount's forward
//! axis, `v` (row) along its left axis, optical axis up.

use crate::geometry::Pose2;
use serde::{Deserialize, Serialize};

/// The lens distortion model and its coefficients.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Lens {
    /// OpenCV radial-tangential: `[k1, k2, p1, p2, k3]`.
    Pinhole([f64; 5]),
    /// OpenCV equidistant fisheye: `[k1, k2, k3, k4]`.
    Fisheye([f64; 4]),
}

impl Lens {
    pub fn model_name(&self) -> &'static str {
        match self {
            Lens::Pinhole(_) => "pinhole",
            Lens::Fisheye(_) => "fisheye",
        }
    }

    pub fn coefficients(&self) -> Vec<f64> {
        match self {
            Lens::Pinhole(k) => k.to_vec(),
            Lens::Fisheye(k) => k.to_vec(),
        }
    }
}

/// Image size, focal lengths, principal point and lens.
#[derive(Clone, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub lens: Lens,
    /// Largest undistorted normalised radius `|(x/z, y/z)|` on which the distortion is
    /// one-to-one; points beyond it fold back and are treated as not imaged.
    max_radius: f64,
}

/// Numerical tolerance of the iterative inverse, in normalised units.
const UNPROJECT_TOL: f64 = 1e-14;

impl Intrinsics {
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64, lens: Lens) -> Self {
        let mut intrinsics = Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            lens,
            max_radius: f64::INFINITY,
        };
        intrinsics.max_radius = monotonic_radius(&lens);
        intrinsics
    }

    /// Largest undistorted normalised radius this lens images one-to-one.
    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    /// The largest undistorted normalised radius out to which this lens samples a plane
    /// facing it at most `max_stretch` times as coarsely as on its axis, both along
    /// and across its radius (the small tangential terms left out); never beyond
    /// [`Intrinsics::max_radius`]. A pinhole lens samples such a plane evenly, so only
    /// its radial distortion stretches it; a fisheye's stretch grows as `1 / cos² θ`
    /// off its axis.
    pub fn radius_within_stretch(&self, max_stretch: f64) -> f64 {
        largest_theta_while(self.max_radius.atan(), |theta| {
            plane_stretch(&self.lens, theta) <= max_stretch
        })
        .tan()
        .min(self.max_radius)
    }

    /// Normalised undistorted point → normalised distorted point (OpenCV's formulas).
    #[inline]
    pub fn distort(&self, normalised: [f64; 2]) -> [f64; 2] {
        let [x, y] = normalised;
        match self.lens {
            Lens::Pinhole([k1, k2, p1, p2, k3]) => {
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                [
                    x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                    y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
                ]
            }
            Lens::Fisheye([k1, k2, k3, k4]) => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-300 {
                    return [x, y];
                }
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                let scale = theta_d / r;
                [x * scale, y * scale]
            }
        }
    }

    /// Projects a normalised undistorted point `(x/z, y/z)` to a pixel `(u, v)`.
    /// Returns `None` for points outside the lens' one-to-one field of view.
    #[inline]
    pub fn project(&self, normalised: [f64; 2]) -> Option<[f64; 2]> {
        let r2 = normalised[0] * normalised[0] + normalised[1] * normalised[1];
        if r2.is_nan() || r2 > self.max_radius * self.max_radius {
            return None;
        }
        let [xd, yd] = self.distort(normalised);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// Inverse of [`Intrinsics::project`], by Newton iteration. Returns `None` when the
    /// pixel has no preimage inside the one-to-one field of view.
    pub fn unproject(&self, pixel: [f64; 2]) -> Option<[f64; 2]> {
        let xd = (pixel[0] - self.cx) / self.fx;
        let yd = (pixel[1] - self.cy) / self.fy;
        if !(xd.is_finite() && yd.is_finite()) {
            return None;
        }
        let normalised = match self.lens {
            Lens::Pinhole(k) => unproject_pinhole(k, [xd, yd], self.max_radius)?,
            Lens::Fisheye(k) => unproject_fisheye(k, [xd, yd], self.max_radius)?,
        };
        // Verify: the inverse must reproduce the pixel.
        let back = self.project(normalised)?;
        let err = (back[0] - pixel[0]).hypot(back[1] - pixel[1]);
        (err < 1e-7).then_some(normalised)
    }

    /// Whether a pixel position lies inside the image (pixel centres at integers).
    #[inline]
    pub fn contains(&self, pixel: [f64; 2]) -> bool {
        pixel[0] >= -0.5
            && pixel[1] >= -0.5
            && pixel[0] <= self.width as f64 - 0.5
            && pixel[1] <= self.height as f64 - 0.5
    }
}

fn unproject_pinhole(k: [f64; 5], distorted: [f64; 2], max_radius: f64) -> Option<[f64; 2]> {
    let [k1, k2, p1, p2, k3] = k;
    let (mut x, mut y) = (distorted[0], distorted[1]);
    for _ in 0..100 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - distorted[0];
        let fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - distorted[1];
        if fx.abs() < UNPROJECT_TOL && fy.abs() < UNPROJECT_TOL {
            return (r2.sqrt() <= max_radius).then_some([x, y]);
        }
        let j11 = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x;
        let j12 = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y;
        let j21 = j12;
        let j22 = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x;
        let det = j11 * j22 - j12 * j21;
        if det.abs() < 1e-300 || !det.is_finite() {
            return None;
        }
        let mut dx = (j22 * fx - j12 * fy) / det;
        let mut dy = (-j21 * fx + j11 * fy) / det;
        // Damp steps that would leave the one-to-one region.
        for _ in 0..30 {
            let (nx, ny) = (x - dx, y - dy);
            if (nx * nx + ny * ny).sqrt() <= max_radius * 1.0001 {
                break;
            }
            dx *= 0.5;
            dy *= 0.5;
        }
        x -= dx;
        y -= dy;
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
    }
    None
}

fn unproject_fisheye(k: [f64; 4], distorted: [f64; 2], max_radius: f64) -> Option<[f64; 2]> {
    let [k1, k2, k3, k4] = k;
    let theta_d = distorted[0].hypot(distorted[1]);
    if theta_d < 1e-300 {
        return Some(distorted);
    }
    let theta_max = max_radius.atan();
    let mut theta = theta_d.min(theta_max);
    for _ in 0..100 {
        let t2 = theta * theta;
        let f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d;
        if f.abs() < UNPROJECT_TOL {
            break;
        }
        let df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
        if df <= 0.0 {
            return None;
        }
        theta = (theta - f / df).clamp(0.0, theta_max);
    }
    if theta >= std::f64::consts::FRAC_PI_2 {
        return None;
    }
    let r = theta.tan();
    let scale = r / theta_d;
    Some([distorted[0] * scale, distorted[1] * scale])
}

/// The radius up to which the radial distortion stays strictly increasing.
fn monotonic_radius(lens: &Lens) -> f64 {
    // Search in theta (the angle off the optical axis) up to just below 90 degrees,
    // which covers both models; step finely enough to catch any fold.
    largest_theta_while(89.5f64.to_radians(), |theta| {
        radial_profile(lens, theta).1 > 0.0
    })
    .tan()
}

/// The largest of 20 000 even steps of `theta` up to `theta_limit` before the first
/// where `keep` fails (0 where the first step fails).
fn largest_theta_while(theta_limit: f64, keep: impl Fn(f64) -> bool) -> f64 {
    const STEPS: usize = 20_000;
    let mut last_good = 0.0;
    for i in 1..=STEPS {
        let theta = theta_limit * i as f64 / STEPS as f64;
        if !keep(theta) {
            break;
        }
        last_good = theta;
    }
    last_good
}

/// The distorted normalised radius `d` at `theta` off the axis, and its slope along the
/// model's own variable: `dd/dρ` (`ρ = tan θ`) for a pinhole lens, `dd/dθ` for a fisheye.
fn radial_profile(lens: &Lens, theta: f64) -> (f64, f64) {
    match *lens {
        Lens::Pinhole([k1, k2, _, _, k3]) => {
            let r = theta.tan();
            let r2 = r * r;
            (
                r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))),
                1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)),
            )
        }
        Lens::Fisheye([k1, k2, k3, k4]) => {
            let t2 = theta * theta;
            (
                theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))),
                1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4))),
            )
        }
    }
}

/// How many times more coarsely than on its axis a lens samples a plane facing it, at
/// `theta` off the axis: the larger of the radial stretch `1 / (dd/dρ)` and the
/// tangential `ρ / d`, where `ρ = tan θ` is the undistorted and `d` the distorted
/// normalised radius.
fn plane_stretch(lens: &Lens, theta: f64) -> f64 {
    let rho = theta.tan();
    let (d, slope) = radial_profile(lens, theta);
    let d_rho = match lens {
        Lens::Pinhole(_) => slope,
        // dθ/dρ = cos² θ.
        Lens::Fisheye(_) => slope * theta.cos().powi(2),
    };
    let tangential = if rho > 1e-12 && d > 0.0 { rho / d } else { 1.0 };
    let radial = if d_rho > 0.0 {
        1.0 / d_rho
    } else {
        f64::INFINITY
    };
    radial.max(tangential)
}

/// One physical camera on the vehicle: intrinsics, planar mount and ceiling distance.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub id: String,
    pub intrinsics: Intrinsics,
    /// `vehicle_from_camera`: the mount's planar pose on the vehicle.
    pub vehicle_from_camera: Pose2,
    /// Distance from the camera centre up to the ceiling plane, metres.
    pub ceiling_distance_m: f64,
}

impl Camera {
    /// The ceiling point a pixel sees, in the mount's (forward, left) axes, metres.
    pub fn pixel_to_ceiling_in_camera(&self, pixel: [f64; 2]) -> Option<[f64; 2]> {
        let [xn, yn] = self.intrinsics.unproject(pixel)?;
        let h = self.ceiling_distance_m;
        Some([h * xn, h * yn])
    }

    /// The pixel that sees a ceiling point given in the mount's (forward, left) axes.
    #[inline]
    pub fn ceiling_in_camera_to_pixel(&self, point_in_camera: [f64; 2]) -> Option<[f64; 2]> {
        let h = self.ceiling_distance_m;
        self.intrinsics
            .project([point_in_camera[0] / h, point_in_camera[1] / h])
    }

    /// The world ceiling point a pixel sees, for a vehicle at `world_from_vehicle`.
    pub fn pixel_to_world(&self, world_from_vehicle: &Pose2, pixel: [f64; 2]) -> Option<[f64; 2]> {
        let point_in_camera = self.pixel_to_ceiling_in_camera(pixel)?;
        Some((*world_from_vehicle * self.vehicle_from_camera).transform(point_in_camera))
    }

    /// The pixel that sees a world ceiling point, for a vehicle at `world_from_vehicle`.
    pub fn world_to_pixel(
        &self,
        world_from_vehicle: &Pose2,
        point_in_world: [f64; 2],
    ) -> Option<[f64; 2]> {
        let camera_from_world = (*world_from_vehicle * self.vehicle_from_camera).inverse();
        self.ceiling_in_camera_to_pixel(camera_from_world.transform(point_in_world))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec_camera() -> Camera {
        Camera {
            id: "c".into(),
            intrinsics: Intrinsics::new(
                640,
                480,
                400.0,
                400.0,
                320.0,
                240.0,
                Lens::Pinhole([0.0; 5]),
            ),
            vehicle_from_camera: Pose2::new(0.5, 0.0, 0.0),
            ceiling_distance_m: 2.0,
        }
    }

    /// The stretch of the plane's sampling at normalised radius `rho` along the x axis,
    /// measured through the projection by finite differences.
    fn measured_stretch(k: &Intrinsics, rho: f64) -> f64 {
        let e = 1e-6;
        let u = |r: f64| k.fx * k.distort([r, 0.0])[0];
        let radial = k.fx / ((u(rho + e) - u(rho - e)) / (2.0 * e));
        let tangential = k.fx * rho / u(rho);
        radial.max(tangential)
    }

    #[test]
    fn a_fisheye_is_kept_within_its_stretch_and_a_pinhole_whole() {
        let fisheye = Intrinsics::new(
            640,
            480,
            270.0,
            270.0,
            319.5,
            239.5,
            Lens::Fisheye([0.04, -0.012, 0.003, -0.0008]),
        );
        let rho = fisheye.radius_within_stretch(3.0);
        // About 55 degrees off the axis, where 1 / cos² θ is 3.
        assert!((rho.atan().to_degrees() - 55.0).abs() < 2.0, "{rho}");
        assert!((measured_stretch(&fisheye, rho) - 3.0).abs() < 0.01);
        assert!(measured_stretch(&fisheye, 0.95 * rho) < 3.0);
        assert!(fisheye.radius_within_stretch(2.0) < rho);
        for lens in [
            Lens::Pinhole([-0.2, 0.05, 0.0005, -0.0003, 0.0]),
            Lens::Pinhole([-0.28, 0.07, 0.0005, -0.0003, 0.0]),
        ] {
            let pinhole = Intrinsics::new(640, 480, 300.0, 300.0, 319.5, 239.5, lens);
            assert_eq!(pinhole.radius_within_stretch(3.0), pinhole.max_radius());
            // Its barrel distortion does stretch it, by less than 3 everywhere.
            let worst = (1..100)
                .map(|i| measured_stretch(&pinhole, pinhole.max_radius() * i as f64 / 100.0))
                .fold(0.0, f64::max);
            assert!(worst > 1.3 && worst < 3.0, "{worst}");
        }
    }

    #[test]
    fn spec_worked_example() {
        let cam = spec_camera();
        let world_from_vehicle = Pose2::new(10.0, 2.0, std::f64::consts::FRAC_PI_2);
        let p = cam
            .pixel_to_world(&world_from_vehicle, [420.0, 240.0])
            .unwrap();
        assert!(
            (p[0] - 10.0).abs() < 1e-12 && (p[1] - 3.0).abs() < 1e-12,
            "{p:?}"
        );
        let p = cam
            .pixel_to_world(&world_from_vehicle, [320.0, 340.0])
            .unwrap();
        assert!(
            (p[0] - 9.5).abs() < 1e-12 && (p[1] - 2.5).abs() < 1e-12,
            "{p:?}"
        );
        let px = cam.world_to_pixel(&world_from_vehicle, [9.5, 2.5]).unwrap();
        assert!((px[0] - 320.0).abs() < 1e-9 && (px[1] - 340.0).abs() < 1e-9);
    }

    fn round_trip_max_error(intrinsics: &Intrinsics) -> (f64, usize) {
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        let step = 4;
        for v in (0..intrinsics.height).step_by(step) {
            for u in (0..intrinsics.width).step_by(step) {
                let pixel = [u as f64 + 0.25, v as f64 + 0.75];
                if let Some(n) = intrinsics.unproject(pixel) {
                    let back = intrinsics.project(n).unwrap();
                    worst = worst.max((back[0] - pixel[0]).hypot(back[1] - pixel[1]));
                    checked += 1;
                }
            }
        }
        (worst, checked)
    }

    #[test]
    fn pinhole_round_trip() {
        let k = Intrinsics::new(
            640,
            480,
            300.0,
            300.0,
            320.0,
            240.0,
            Lens::Pinhole([-0.2, 0.05, 0.001, -0.0005, 0.0]),
        );
        let (worst, checked) = round_trip_max_error(&k);
        assert_eq!(
            checked,
            160 * 120,
            "every pixel is inside the one-to-one field"
        );
        assert!(worst < 1e-6, "worst {worst}");
    }

    #[test]
    fn fisheye_round_trip() {
        let k = Intrinsics::new(
            640,
            480,
            250.0,
            250.0,
            320.0,
            240.0,
            Lens::Fisheye([0.05, -0.01, 0.004, -0.001]),
        );
        let (worst, checked) = round_trip_max_error(&k);
        assert!(checked > 18_000);
        assert!(worst < 1e-6, "worst {worst}");
    }

    #[test]
    fn folded_points_are_not_imaged() {
        // Strong barrel distortion folds back beyond some radius.
        let k = Intrinsics::new(
            640,
            480,
            300.0,
            300.0,
            320.0,
            240.0,
            Lens::Pinhole([-0.5, 0.0, 0.0, 0.0, 0.0]),
        );
        let r_max = k.max_radius();
        assert!((r_max - (1.0f64 / 1.5).sqrt()).abs() < 1e-3, "{r_max}");
        assert!(k.project([r_max * 1.01, 0.0]).is_none());
        assert!(k.project([r_max * 0.99, 0.0]).is_some());
    }
}
