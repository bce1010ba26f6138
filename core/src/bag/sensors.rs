//! Turning messages into what a survey holds: the odometry as a track interpolated at
//! image stamps, the camera from a `CameraInfo`, and the mount from the chain of
//! `/tf_static` transforms (the optical axis must look up).

use super::cdr::{self, Stamp, Transform};
use super::import::{MAX_TILT_RAD, ODOMETRY_GAP_S, TF_STATIC};
use crate::camera::{Camera, Intrinsics, Lens};
use crate::geometry::{Pose2, wrap_angle};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::collections::HashMap;

/// A time series of planar poses, sorted by stamp.
#[derive(Default)]
pub(super) struct Track {
    samples: Vec<(i64, Pose2)>,
    pub(super) out_of_order: u64,
}

impl Track {
    pub(super) fn push(&mut self, stamp: Stamp, pose: Pose2) {
        if self.samples.last().is_some_and(|&(t, _)| stamp.0 < t) {
            self.out_of_order += 1;
        }
        self.samples.push((stamp.0, pose));
    }

    pub(super) fn finish(&mut self) {
        self.samples.sort_by_key(|s| s.0);
        self.samples.dedup_by_key(|s| s.0);
    }

    /// The pose at `stamp`, interpolated between the samples either side when both are
    /// within [`ODOMETRY_GAP_S`]; exact at a sample's own stamp.
    pub(super) fn at(&self, stamp: Stamp) -> Result<Pose2, String> {
        let t = stamp.0;
        let i = self.samples.partition_point(|s| s.0 < t);
        if let Some(&(ts, pose)) = self.samples.get(i)
            && ts == t
        {
            return Ok(pose);
        }
        let gap = (ODOMETRY_GAP_S * 1e9) as i64;
        let (Some(&(t0, p0)), Some(&(t1, p1))) = (
            i.checked_sub(1).and_then(|j| self.samples.get(j)),
            self.samples.get(i),
        ) else {
            return Err(if self.samples.is_empty() {
                "no odometry in the bag".into()
            } else if i == 0 {
                "before the first odometry message".into()
            } else {
                "after the last odometry message".into()
            });
        };
        if t - t0 > gap || t1 - t > gap {
            return Err(format!(
                "no odometry within {ODOMETRY_GAP_S} s on both sides (the nearest are {:.3} s before and {:.3} s after)",
                (t - t0) as f64 * 1e-9,
                (t1 - t) as f64 * 1e-9
            ));
        }
        let w = (t - t0) as f64 / (t1 - t0) as f64;
        Ok(Pose2::new(
            p0.x + w * (p1.x - p0.x),
            p0.y + w * (p1.y - p0.y),
            wrap_angle(p0.theta + w * wrap_angle(p1.theta - p0.theta)),
        ))
    }
}

fn isometry(t: &Transform) -> Isometry3<f64> {
    let [x, y, z, w] = t.rotation;
    let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    Isometry3::from_parts(Translation3::from(Vector3::from(t.translation)), q)
}

fn yaw_of(t: &Transform) -> f64 {
    let x_axis = isometry(t).rotation * Vector3::x();
    x_axis.y.atan2(x_axis.x)
}

/// `vehicle_from_camera` from the static transforms: the chain from the vehicle frame
/// and from the camera's optical frame up to a common root.
pub(super) fn mount_from_tf(
    transforms: &HashMap<String, (String, Transform)>,
    vehicle: &str,
    camera: &str,
) -> Result<Pose2, String> {
    // root_from_frame for every ancestor of `frame`, the frame itself included.
    let chain = |frame: &str| -> Vec<(String, Isometry3<f64>)> {
        let mut out = vec![(frame.to_string(), Isometry3::identity())];
        let mut current = frame.to_string();
        let mut child_from_here = Isometry3::identity();
        while let Some((parent, parent_from_child)) = transforms.get(&current) {
            if out.len() > 64 || out.iter().any(|(f, _)| f == parent) {
                break;
            }
            child_from_here = isometry(parent_from_child) * child_from_here;
            out.push((parent.clone(), child_from_here));
            current = parent.clone();
        }
        out
    };
    // `ancestor_from_frame` pairs.
    let from_vehicle = chain(vehicle);
    let from_camera = chain(camera);
    let Some((ancestor_from_camera, ancestor_from_vehicle)) =
        from_camera.iter().find_map(|(frame, a_from_c)| {
            from_vehicle
                .iter()
                .find(|(f, _)| f == frame)
                .map(|(_, a_from_v)| (*a_from_c, *a_from_v))
        })
    else {
        return Err(format!(
            "{TF_STATIC} has no chain of transforms from `{vehicle}` (the odometry's child frame) to `{camera}` (the images' frame)"
        ));
    };
    let vehicle_from_camera = ancestor_from_vehicle.inverse() * ancestor_from_camera;
    let optical_z = vehicle_from_camera.rotation * Vector3::z();
    let tilt = optical_z.z.clamp(-1.0, 1.0).acos();
    if tilt > MAX_TILT_RAD {
        return Err(format!(
            "the camera `{camera}` does not look up: its optical axis is {:.1} degrees from the vehicle's +z (at most {:.0} allowed); timtam maps ceilings with an upward camera",
            tilt.to_degrees(),
            MAX_TILT_RAD.to_degrees()
        ));
    }
    let optical_x = vehicle_from_camera.rotation * Vector3::x();
    let t = vehicle_from_camera.translation.vector;
    Ok(Pose2::new(t.x, t.y, optical_x.y.atan2(optical_x.x)))
}

/// The survey camera from a `CameraInfo`.
pub(super) fn camera_from_info(
    info: &cdr::CameraInfo,
    ceiling_distance_m: f64,
) -> Result<Camera, String> {
    let k = info.k;
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    if !(fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite()) {
        return Err(format!(
            "K = {k:?} has no positive focal lengths: the camera is not calibrated"
        ));
    }
    if info.width == 0 || info.height == 0 {
        return Err(format!("the image size is {}x{}", info.width, info.height));
    }
    if info.binning_x > 1 || info.binning_y > 1 {
        return Err(format!(
            "binning {}x{} is not supported: record the camera unbinned",
            info.binning_x, info.binning_y
        ));
    }
    let pad = |n: usize| -> Result<Vec<f64>, String> {
        if info.d.len() > n || info.d.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "`{}` takes at most {n} distortion coefficients, the message has {:?}",
                info.distortion_model, info.d
            ));
        }
        let mut d = info.d.clone();
        d.resize(n, 0.0);
        Ok(d)
    };
    let lens = match info.distortion_model.as_str() {
        "plumb_bob" => {
            let d = pad(5)?;
            Lens::Pinhole([d[0], d[1], d[2], d[3], d[4]])
        }
        "equidistant" => {
            let d = pad(4)?;
            Lens::Fisheye([d[0], d[1], d[2], d[3]])
        }
        "" if info.d.iter().all(|&v| v == 0.0) => Lens::Pinhole([0.0; 5]),
        other => {
            return Err(format!(
                "distortion model `{other}` is not supported (plumb_bob or equidistant)"
            ));
        }
    };
    Ok(Camera {
        id: "camera".into(),
        intrinsics: Intrinsics::new(info.width, info.height, fx, fy, cx, cy, lens),
        vehicle_from_camera: Pose2::IDENTITY,
        ceiling_distance_m,
    })
}

pub(super) fn planar(t: &Transform) -> Pose2 {
    Pose2::new(t.translation[0], t.translation[1], yaw_of(t))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(x: f64, y: f64, z: f64, q: [f64; 4]) -> Transform {
        Transform {
            translation: [x, y, z],
            rotation: q,
        }
    }

    #[test]
    fn the_mount_follows_a_chain_of_static_transforms() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let mut transforms = HashMap::new();
        // base_link -> camera_link: 0.5 m forward, 1.2 m up, yawed 90 degrees.
        transforms.insert(
            "camera_link".to_string(),
            ("base_link".to_string(), tf(0.5, 0.1, 1.2, [0.0, 0.0, s, s])),
        );
        // camera_link -> optical frame: identity (optical z already up).
        transforms.insert(
            "camera_optical".to_string(),
            (
                "camera_link".to_string(),
                tf(0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 1.0]),
            ),
        );
        let mount = mount_from_tf(&transforms, "base_link", "camera_optical").unwrap();
        assert!((mount.x - 0.5).abs() < 1e-12 && (mount.y - 0.1).abs() < 1e-12);
        assert!((mount.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // A camera looking forward (optical z along the vehicle's x) is refused.
        transforms.insert(
            "camera_optical".to_string(),
            ("base_link".to_string(), tf(0.0, 0.0, 0.0, [0.0, s, 0.0, s])),
        );
        let err = mount_from_tf(&transforms, "base_link", "camera_optical").unwrap_err();
        assert!(
            err.contains("does not look up") && err.contains("90.0 degrees"),
            "{err}"
        );
        let err = mount_from_tf(&transforms, "base_link", "elsewhere").unwrap_err();
        assert!(err.contains("no chain"), "{err}");
    }

    #[test]
    fn odometry_is_interpolated_only_between_close_samples() {
        let mut track = Track::default();
        track.push(Stamp(1_000_000_000), Pose2::new(0.0, 0.0, 3.1));
        track.push(Stamp(1_200_000_000), Pose2::new(1.0, 2.0, -3.1));
        track.push(Stamp(3_000_000_000), Pose2::new(5.0, 2.0, 0.0));
        track.finish();
        let p = track.at(Stamp(1_100_000_000)).unwrap();
        assert!((p.x - 0.5).abs() < 1e-12 && (p.y - 1.0).abs() < 1e-12);
        // Across the +-pi seam, the short way round.
        assert!(p.theta.abs() > 3.1, "{}", p.theta);
        assert_eq!(track.at(Stamp(1_200_000_000)).unwrap().x, 1.0);
        assert!(
            track
                .at(Stamp(2_000_000_000))
                .unwrap_err()
                .contains("within")
        );
        assert!(track.at(Stamp(0)).unwrap_err().contains("before the first"));
        assert!(
            track
                .at(Stamp(4_000_000_000))
                .unwrap_err()
                .contains("after the last")
        );
    }

    #[test]
    fn camera_info_models_map_to_lenses() {
        let mut info = cdr::CameraInfo {
            header: cdr::Header {
                stamp: Stamp(0),
                frame_id: "cam".into(),
            },
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![-0.2, 0.05, 0.0005, -0.0003, 0.0],
            k: [300.0, 0.0, 319.5, 0.0, 301.0, 239.5, 0.0, 0.0, 1.0],
            binning_x: 0,
            binning_y: 0,
        };
        let cam = camera_from_info(&info, 2.5).unwrap();
        assert_eq!(
            cam.intrinsics.lens,
            Lens::Pinhole([-0.2, 0.05, 0.0005, -0.0003, 0.0])
        );
        assert_eq!((cam.intrinsics.fx, cam.intrinsics.fy), (300.0, 301.0));
        info.distortion_model = "equidistant".into();
        info.d = vec![0.1, 0.01, 0.0, 0.0];
        let cam = camera_from_info(&info, 2.5).unwrap();
        assert_eq!(cam.intrinsics.lens, Lens::Fisheye([0.1, 0.01, 0.0, 0.0]));
        info.distortion_model = "rational_polynomial".into();
        let err = camera_from_info(&info, 2.5).unwrap_err();
        assert!(err.contains("rational_polynomial"), "{err}");
    }
}
