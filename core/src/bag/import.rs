//! A bag to a survey log (spec 3.1), in two streaming passes. The first reads the
//! small messages (camera info, odometry, ground truth, `/tf_static`) and only the
//! header of each image; the second interpolates the odometry at each image's stamp,
//! keeps a keyframe every `keyframe_m` metres or `keyframe_rad` radians of travel, and
//! writes it. Memory holds the odometry and one image, whatever the bag's length.
//! Whatever is left out is reported with its topic and stamp.

use super::cdr::{self, Stamp, Transform};
use super::storage::{self, RawMessage, ReadEnd};
use super::{Bag, BagError, Topic};
use crate::camera::{Camera, Intrinsics, Lens};
use crate::geometry::{Pose2, wrap_angle};
use crate::survey::{Frame, Manifest, Role, SurveyData};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

pub const IMAGE: &str = "sensor_msgs/msg/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
pub const TF_STATIC: &str = "/tf_static";

/// Odometry further than this from an image's stamp on either side does not place it.
pub const ODOMETRY_GAP_S: f64 = 0.5;
/// The most problems kept in a report (the count goes on).
const PROBLEMS_KEPT: usize = 500;
/// The optical axis may lean this far from the vehicle's `+z`.
pub const MAX_TILT_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// What to import and how.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportOptions {
    /// Topics; `None` picks the one topic of the type.
    pub image_topic: Option<String>,
    pub camera_info_topic: Option<String>,
    pub odom_topic: Option<String>,
    /// A `nav_msgs/msg/Odometry` topic in the world frame that fills `gt_*`.
    pub gt_topic: Option<String>,
    pub ceiling_distance_m: f64,
    /// Keyframe spacing: a frame is kept once odometry has moved this far, or turned
    /// `keyframe_rad`, since the last one kept.
    pub keyframe_m: f64,
    pub keyframe_rad: f64,
    pub role: Role,
    /// The survey's name; the bag's file name when `None`.
    pub name: Option<String>,
    /// Time range, seconds from the first image's stamp.
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            image_topic: None,
            camera_info_topic: None,
            odom_topic: None,
            gt_topic: None,
            ceiling_distance_m: 2.5,
            keyframe_m: 0.1,
            keyframe_rad: 0.05,
            role: Role::Reference,
            name: None,
            start_s: None,
            end_s: None,
        }
    }
}

/// Something left out or odd, with the topic and stamp it concerns.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Problem {
    pub topic: String,
    /// Header stamp `sec.nanosec`, where the message had one.
    pub stamp: Option<String>,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.stamp {
            Some(s) => write!(f, "{} at {s}: {}", self.topic, self.message),
            None => write!(f, "{}: {}", self.topic, self.message),
        }
    }
}

/// What an import did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ImportReport {
    pub image_topic: String,
    pub camera_info_topic: String,
    pub odom_topic: String,
    pub gt_topic: Option<String>,
    /// Image messages on the image topic.
    pub images_seen: u64,
    /// Frames written.
    pub frames: usize,
    /// Images dropped because the vehicle had not moved a keyframe spacing.
    pub within_keyframe_spacing: u64,
    /// Images outside `start_s..end_s`.
    pub outside_time_range: u64,
    /// Images left out for a reason in `problems`.
    pub images_left_out: u64,
    pub problems: Vec<Problem>,
    /// Problems beyond those kept in `problems`.
    pub problems_not_listed: u64,
    /// Where a bag cut short stops, in words.
    pub truncated: Option<String>,
    /// The mount found (`vehicle_from_camera`), or the identity with a problem listed.
    pub mount: Pose2,
    pub bytes: u64,
    pub seconds: f64,
}

impl ImportReport {
    fn problem(&mut self, topic: &str, stamp: Option<Stamp>, message: impl Into<String>) {
        if self.problems.len() < PROBLEMS_KEPT {
            self.problems.push(Problem {
                topic: topic.to_string(),
                stamp: stamp.map(|s| s.to_string()),
                message: message.into(),
            });
        } else {
            self.problems_not_listed += 1;
        }
    }

    /// One line for the command line and the studio.
    pub fn describe(&self) -> String {
        let mut line = format!(
            "{} frames from {} images on {} ({} within the keyframe spacing, {} outside the time range, {} left out), {:.0} MB in {:.1} s",
            self.frames,
            self.images_seen,
            self.image_topic,
            self.within_keyframe_spacing,
            self.outside_time_range,
            self.images_left_out,
            self.bytes as f64 / 1e6,
            self.seconds
        );
        if let Some(t) = &self.truncated {
            line.push_str(&format!("; the bag is cut short: {t}"));
        }
        line
    }
}

/// Where an import is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImportProgress {
    /// 1: reading odometry and the camera; 2: writing frames.
    pub pass: u8,
    pub bytes: u64,
    pub total_bytes: u64,
    pub frames: usize,
}

impl ImportProgress {
    /// Both passes together, 0 to 1.
    pub fn fraction(&self) -> f32 {
        let part = self.bytes as f64 / self.total_bytes.max(1) as f64;
        ((self.pass.saturating_sub(1) as f64 + part.min(1.0)) / 2.0) as f32
    }
}

/// The topic `flag` names, or the only one of `types` (not counting `exclude`, nor
/// topics without messages when another has some): an index into `topics`.
pub fn pick_topic(
    topics: &[Topic],
    named: Option<&str>,
    types: &[&str],
    flag: &str,
    exclude: &[&str],
) -> Result<usize, BagError> {
    if let Some(name) = named {
        let Some(i) = topics.iter().position(|t| t.name == name) else {
            return Err(BagError::Topic(format!(
                "{flag} {name}: the bag has no such topic (`timtam import-bag BAG --list` lists them)"
            )));
        };
        if !types.contains(&topics[i].type_name.as_str()) {
            return Err(BagError::Topic(format!(
                "{flag} {name}: the topic is {}, not {}",
                topics[i].type_name,
                types.join(" or ")
            )));
        }
        return Ok(i);
    }
    let mut found: Vec<usize> = (0..topics.len())
        .filter(|&i| {
            types.contains(&topics[i].type_name.as_str())
                && !exclude.contains(&topics[i].name.as_str())
        })
        .collect();
    // A topic advertised but never published does not count against the one that was.
    if found.iter().any(|&i| topics[i].count > 0) {
        found.retain(|&i| topics[i].count > 0);
    }
    match found.as_slice() {
        [i] => Ok(*i),
        [] => Err(BagError::Topic(format!(
            "the bag has no {} topic (needed; {flag} names one)",
            types.join(" or ")
        ))),
        many => Err(BagError::Topic(format!(
            "the bag has {} {} topics ({}): name one with {flag}",
            many.len(),
            types.join(" or "),
            many.iter()
                .map(|&i| topics[i].name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// A time series of planar poses, sorted by stamp.
#[derive(Default)]
struct Track {
    samples: Vec<(i64, Pose2)>,
    out_of_order: u64,
}

impl Track {
    fn push(&mut self, stamp: Stamp, pose: Pose2) {
        if self.samples.last().is_some_and(|&(t, _)| stamp.0 < t) {
            self.out_of_order += 1;
        }
        self.samples.push((stamp.0, pose));
    }

    fn finish(&mut self) {
        self.samples.sort_by_key(|s| s.0);
        self.samples.dedup_by_key(|s| s.0);
    }

    /// The pose at `stamp`, interpolated between the samples either side when both are
    /// within [`ODOMETRY_GAP_S`]; exact at a sample's own stamp.
    fn at(&self, stamp: Stamp) -> Result<Pose2, String> {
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
fn mount_from_tf(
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
fn camera_from_info(info: &cdr::CameraInfo, ceiling_distance_m: f64) -> Result<Camera, String> {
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

fn planar(t: &Transform) -> Pose2 {
    Pose2::new(t.translation[0], t.translation[1], yaw_of(t))
}

/// What the first pass gathers.
#[derive(Default)]
struct Gathered {
    camera_info: Option<(Stamp, cdr::CameraInfo)>,
    odometry: Track,
    gt: Track,
    vehicle_frame: Option<String>,
    image_frame: Option<String>,
    first_image: Option<Stamp>,
    tf_static: HashMap<String, (String, Transform)>,
    saw_tf_static: bool,
}

/// Reads every storage file of the bag in order; stops with `Cancelled` when asked.
fn read_all(
    bag: &Bag,
    topics: &mut Vec<Topic>,
    pass: u8,
    frames: &dyn Fn() -> usize,
    progress: &mut dyn FnMut(ImportProgress),
    cancel: &AtomicBool,
    visit: &mut dyn FnMut(RawMessage),
) -> Result<ReadEnd, BagError> {
    let mut done_bytes = 0;
    for file in &bag.files {
        let mut on_message = |m: RawMessage| {
            if cancel.load(Ordering::Relaxed) {
                return ControlFlow::Break(());
            }
            visit(m);
            ControlFlow::Continue(())
        };
        let mut on_bytes = |bytes: u64| {
            progress(ImportProgress {
                pass,
                bytes: done_bytes + bytes,
                total_bytes: bag.total_bytes,
                frames: frames(),
            })
        };
        let end = storage::read(file, topics, &mut on_message, &mut on_bytes)?;
        match end {
            ReadEnd::Complete => {}
            ReadEnd::Stopped => return Err(BagError::Cancelled),
            ReadEnd::Truncated { at_byte, why } => {
                return Ok(ReadEnd::Truncated {
                    at_byte,
                    why: format!("{}: {why}", file.path().display()),
                });
            }
        }
        done_bytes += std::fs::metadata(file.path()).map(|m| m.len()).unwrap_or(0);
    }
    Ok(ReadEnd::Complete)
}

/// Imports `bag` into a survey folder `out`, replacing it whole when the import
/// succeeds (a failed or cancelled import leaves it as it was).
pub fn import_bag(
    bag: &Bag,
    options: &ImportOptions,
    out: &Path,
    progress: &mut dyn FnMut(ImportProgress),
    cancel: &AtomicBool,
) -> Result<ImportReport, BagError> {
    let started = std::time::Instant::now();
    if !(options.ceiling_distance_m > 0.0 && options.ceiling_distance_m < 1000.0) {
        return Err(BagError::Topic(format!(
            "--ceiling-distance-m {}: must be above 0 and below 1000 m",
            options.ceiling_distance_m
        )));
    }
    if !(options.keyframe_m >= 0.0 && options.keyframe_rad >= 0.0) {
        return Err(BagError::Topic(
            "--keyframe-m and --keyframe-rad must be 0 or more".into(),
        ));
    }
    let (topics, _) = bag.topics()?;
    let image_topic = pick_topic(
        &topics,
        options.image_topic.as_deref(),
        &[IMAGE, COMPRESSED_IMAGE],
        "--image-topic",
        &[],
    )?;
    let info_topic = pick_topic(
        &topics,
        options.camera_info_topic.as_deref(),
        &[CAMERA_INFO],
        "--camera-info-topic",
        &[],
    )?;
    let gt_topic = match &options.gt_topic {
        Some(name) => Some(pick_topic(
            &topics,
            Some(name),
            &[ODOMETRY],
            "--gt-topic",
            &[],
        )?),
        None => None,
    };
    let exclude: Vec<&str> = options.gt_topic.as_deref().into_iter().collect();
    let odom_topic = pick_topic(
        &topics,
        options.odom_topic.as_deref(),
        &[ODOMETRY],
        "--odom-topic",
        &exclude,
    )?;
    let names: Vec<String> = topics.iter().map(|t| t.name.clone()).collect();
    let compressed = topics[image_topic].type_name == COMPRESSED_IMAGE;
    let mut report = ImportReport {
        image_topic: names[image_topic].clone(),
        camera_info_topic: names[info_topic].clone(),
        odom_topic: names[odom_topic].clone(),
        gt_topic: gt_topic.map(|i| names[i].clone()),
        ..Default::default()
    };
    for w in &bag.warnings {
        report.problem("bag", None, w.clone());
    }

    // Pass 1: everything but the pixels. Topic indices stay those of `topics`: the
    // reader appends only topics `topics()` did not see.
    let mut g = Gathered::default();
    let mut read_topics = topics.clone();
    for t in &mut read_topics {
        t.count = 0;
    }
    let mut pass_problems: Vec<(usize, Option<Stamp>, String)> = Vec::new();
    let end1 = read_all(
        bag,
        &mut read_topics,
        1,
        &|| 0,
        progress,
        cancel,
        &mut |m| {
            let topic = m.topic;
            let name = names.get(topic).map(String::as_str).unwrap_or("");
            if topic == image_topic {
                match cdr::header_only(m.data) {
                    Ok(h) => {
                        g.first_image = Some(g.first_image.map_or(h.stamp, |s| s.min(h.stamp)));
                        if g.image_frame.is_none() {
                            g.image_frame = Some(h.frame_id);
                        }
                    }
                    Err(e) => pass_problems.push((topic, None, format!("undecodable header: {e}"))),
                }
            } else if topic == info_topic {
                match cdr::camera_info(m.data) {
                    Ok(info) => match &g.camera_info {
                        None => g.camera_info = Some((info.header.stamp, info)),
                        Some((_, first))
                            if first.k != info.k
                                || first.d != info.d
                                || first.width != info.width
                                || first.distortion_model != info.distortion_model =>
                        {
                            pass_problems.push((
                            topic,
                            Some(info.header.stamp),
                            "the calibration differs from the first CameraInfo's; the first is used".into(),
                        ));
                        }
                        Some(_) => {}
                    },
                    Err(e) => pass_problems.push((topic, None, format!("undecodable: {e}"))),
                }
            } else if topic == odom_topic || Some(topic) == gt_topic {
                match cdr::odometry(m.data) {
                    Ok(o) => {
                        if topic == odom_topic {
                            if g.vehicle_frame.is_none() {
                                g.vehicle_frame = Some(o.child_frame_id.clone());
                            }
                            g.odometry.push(o.header.stamp, planar(&o.pose));
                        } else {
                            g.gt.push(o.header.stamp, planar(&o.pose));
                        }
                    }
                    Err(e) => pass_problems.push((topic, None, format!("undecodable: {e}"))),
                }
            } else if name == TF_STATIC {
                g.saw_tf_static = true;
                match cdr::tf_message(m.data) {
                    Ok(transforms) => {
                        for t in transforms {
                            g.tf_static.insert(t.child, (t.parent, t.parent_from_child));
                        }
                    }
                    Err(e) => pass_problems.push((topic, None, format!("undecodable: {e}"))),
                }
            }
        },
    )?;
    for (topic, stamp, message) in pass_problems.drain(..) {
        report.problem(&names[topic], stamp, message);
    }
    if let ReadEnd::Truncated { at_byte, why } = &end1 {
        report.truncated = Some(format!(
            "reading stopped after {at_byte} bytes ({why}); what came before is imported"
        ));
    }
    g.odometry.finish();
    g.gt.finish();
    for (track, topic) in [
        (&g.odometry, odom_topic),
        (&g.gt, gt_topic.unwrap_or(odom_topic)),
    ] {
        if track.out_of_order > 0 {
            report.problem(
                &names[topic],
                None,
                format!(
                    "{} messages with stamps out of order; sorted by stamp",
                    track.out_of_order
                ),
            );
        }
    }
    let Some((info_stamp, info)) = &g.camera_info else {
        return Err(BagError::Topic(format!(
            "{}: no decodable {CAMERA_INFO} message in the bag: the camera's calibration is needed",
            names[info_topic]
        )));
    };
    let mut camera =
        camera_from_info(info, options.ceiling_distance_m).map_err(|why| BagError::Message {
            topic: names[info_topic].clone(),
            stamp: info_stamp.to_string(),
            why,
        })?;
    let image_frame = g
        .image_frame
        .clone()
        .filter(|f| !f.is_empty())
        .unwrap_or_else(|| info.header.frame_id.clone());
    let vehicle_frame = g.vehicle_frame.clone().unwrap_or_default();
    if g.saw_tf_static {
        camera.vehicle_from_camera = mount_from_tf(&g.tf_static, &vehicle_frame, &image_frame)
            .map_err(|why| BagError::Message {
                topic: TF_STATIC.into(),
                stamp: "static".into(),
                why,
            })?;
    } else {
        report.problem(
            TF_STATIC,
            None,
            format!(
                "the bag has no {TF_STATIC}: the mount is taken as (0, 0, 0), the camera's image `u` along the vehicle's forward axis"
            ),
        );
    }
    report.mount = camera.vehicle_from_camera;
    let (width, height) = (camera.intrinsics.width, camera.intrinsics.height);

    // Pass 2: the frames.
    let tx = crate::io::FolderTransaction::begin(out)?;
    let images = tx.path().join("images");
    crate::io::create_dir_all(&images)?;
    let first = g.first_image.unwrap_or(Stamp(0));
    let range = (
        options.start_s.map(|s| first.0 + (s * 1e9) as i64),
        options.end_s.map(|s| first.0 + (s * 1e9) as i64),
    );
    let mut frames: Vec<Frame> = Vec::new();
    let frame_count = std::cell::Cell::new(0usize);
    let mut last_stamp: Option<Stamp> = None;
    let mut last_kept: Option<Pose2> = None;
    let mut write_error: Option<BagError> = None;
    let mut read_topics = topics.clone();
    let image_name = names[image_topic].clone();
    let end2 = read_all(
        bag,
        &mut read_topics,
        2,
        &|| frame_count.get(),
        progress,
        cancel,
        &mut |m| {
            if m.topic != image_topic || write_error.is_some() {
                return;
            }
            report.images_seen += 1;
            let header = match cdr::header_only(m.data) {
                Ok(h) => h,
                Err(e) => {
                    report.images_left_out += 1;
                    report.problem(&image_name, None, format!("undecodable: {e}"));
                    return;
                }
            };
            let stamp = header.stamp;
            if range.0.is_some_and(|s| stamp.0 < s) || range.1.is_some_and(|e| stamp.0 > e) {
                report.outside_time_range += 1;
                return;
            }
            if let Some(last) = last_stamp
                && stamp <= last
            {
                report.images_left_out += 1;
                report.problem(
                    &image_name,
                    Some(stamp),
                    format!("stamp out of order (not after the previous image's {last}); left out"),
                );
                return;
            }
            last_stamp = Some(stamp);
            let odom = match g.odometry.at(stamp) {
                Ok(p) => p,
                Err(why) => {
                    report.images_left_out += 1;
                    report.problem(&image_name, Some(stamp), format!("{why}; left out"));
                    return;
                }
            };
            if let Some(last) = last_kept {
                let moved = (odom.x - last.x).hypot(odom.y - last.y);
                let turned = wrap_angle(odom.theta - last.theta).abs();
                if moved < options.keyframe_m && turned < options.keyframe_rad {
                    report.within_keyframe_spacing += 1;
                    return;
                }
            }
            let frame_id = format!("f{:06}", frames.len());
            let written = if compressed {
                write_compressed(m.data, &images, &frame_id, width, height)
            } else {
                write_raw(m.data, &images, &frame_id, width, height)
            };
            let image = match written {
                Ok(Ok(image)) => image,
                Ok(Err(why)) => {
                    report.images_left_out += 1;
                    report.problem(&image_name, Some(stamp), format!("{why}; left out"));
                    return;
                }
                Err(e) => {
                    write_error = Some(e);
                    return;
                }
            };
            let gt = match gt_topic {
                None => None,
                Some(t) => match g.gt.at(stamp) {
                    Ok(p) => Some(p),
                    Err(why) => {
                        report.problem(&names[t], Some(stamp), format!("no ground truth: {why}"));
                        None
                    }
                },
            };
            last_kept = Some(odom);
            frames.push(Frame {
                frame_id,
                time_s: stamp.seconds(),
                camera: 0,
                image,
                role: options.role,
                level: None,
                odom: Some(odom),
                surveyed: None,
                coarse: None,
                coarse_sigma: None,
                gt,
            });
            frame_count.set(frames.len());
        },
    )?;
    if let Some(e) = write_error {
        return Err(e);
    }
    if report.truncated.is_none()
        && let ReadEnd::Truncated { at_byte, why } = &end2
    {
        report.truncated = Some(format!(
            "reading stopped after {at_byte} bytes ({why}); what came before is imported"
        ));
    }
    if let Some(at) = &report.truncated {
        let last = last_stamp.map(|s| s.to_string()).unwrap_or("none".into());
        report.problem(
            "bag",
            None,
            format!("cut short, {at}; the last image read is stamped {last}"),
        );
    }
    report.frames = frames.len();
    if frames.is_empty() {
        return Err(BagError::NothingImported(format!(
            "{} images on {}, {} left out: {}",
            report.images_seen,
            report.image_topic,
            report.images_left_out,
            report
                .problems
                .first()
                .map(|p| p.to_string())
                .unwrap_or_else(|| "none was in the time range".into())
        )));
    }
    let name = options.name.clone().unwrap_or_else(|| {
        bag.path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "bag".into())
    });
    let data = SurveyData {
        manifest: Manifest {
            name,
            cameras: vec![camera],
        },
        frames,
        ..Default::default()
    };
    data.write(tx.path())?;
    tx.commit()?;
    report.bytes = bag.total_bytes;
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// The file a compressed image is kept in, its bytes as they are; `Ok(Err)` for an
/// image left out, `Err` for a failed write.
fn write_compressed(
    data: &[u8],
    images: &Path,
    frame_id: &str,
    width: u32,
    height: u32,
) -> Result<Result<String, String>, BagError> {
    let msg = match cdr::compressed_image(data) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("undecodable: {e}"))),
    };
    let format = msg.format.to_ascii_lowercase();
    let (ext, magic_ok) = if format.contains("png") {
        ("png", msg.data.starts_with(&[0x89, b'P', b'N', b'G']))
    } else if format.contains("jpeg") || format.contains("jpg") {
        ("jpg", msg.data.starts_with(&[0xFF, 0xD8]))
    } else {
        return Ok(Err(format!(
            "compressed format `{}` is not supported (jpeg or png)",
            msg.format
        )));
    };
    if !magic_ok {
        return Ok(Err(format!(
            "the data is not a {ext} file although the format says `{}`",
            msg.format
        )));
    }
    let size = image::ImageReader::new(std::io::Cursor::new(msg.data))
        .with_guessed_format()
        .map_err(|e| e.to_string())
        .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()));
    match size {
        Ok((w, h)) if (w, h) == (width, height) => {}
        Ok((w, h)) => {
            return Ok(Err(format!(
                "the image is {w}x{h}, the camera's calibration is for {width}x{height}"
            )));
        }
        Err(e) => return Ok(Err(format!("the {ext} cannot be read: {e}"))),
    }
    let name = format!("images/{frame_id}.{ext}");
    crate::io::write_atomic(&images.join(format!("{frame_id}.{ext}")), msg.data)?;
    Ok(Ok(name))
}

/// A raw image written as a PNG (grey 8 or 16 bit, or RGB), rows packed.
fn write_raw(
    data: &[u8],
    images: &Path,
    frame_id: &str,
    width: u32,
    height: u32,
) -> Result<Result<String, String>, BagError> {
    let msg = match cdr::image(data) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("undecodable: {e}"))),
    };
    if (msg.width, msg.height) != (width, height) {
        return Ok(Err(format!(
            "the image is {}x{}, the camera's calibration is for {width}x{height}",
            msg.width, msg.height
        )));
    }
    let (channels, bytes_per_sample) = match msg.encoding.as_str() {
        "mono8" | "8UC1" => (1, 1),
        "mono16" | "16UC1" => (1, 2),
        "rgb8" | "bgr8" => (3, 1),
        "rgba8" | "bgra8" => (4, 1),
        other => {
            return Ok(Err(format!(
                "encoding `{other}` is not supported (mono8, mono16, rgb8, bgr8, rgba8, bgra8)"
            )));
        }
    };
    let (w, h) = (width as usize, height as usize);
    let row = w * channels * bytes_per_sample;
    let step = msg.step as usize;
    if step < row || msg.data.len() < step.saturating_mul(h - 1) + row {
        return Ok(Err(format!(
            "{} bytes with step {step} cannot hold {w}x{h} {}",
            msg.data.len(),
            msg.encoding
        )));
    }
    let rows = (0..h).map(|y| &msg.data[y * step..y * step + row]);
    let path = images.join(format!("{frame_id}.png"));
    match (channels, bytes_per_sample) {
        (1, 1) => {
            let pixels: Vec<u8> = rows.flatten().copied().collect();
            crate::imageio::save_png_u8(&path, width, height, &pixels)?;
        }
        (1, _) => {
            let pixels: Vec<u16> = rows
                .flat_map(|r| r.chunks_exact(2))
                .map(|b| match msg.is_bigendian {
                    true => u16::from_be_bytes([b[0], b[1]]),
                    false => u16::from_le_bytes([b[0], b[1]]),
                })
                .collect();
            crate::imageio::save_png_u16(&path, width, height, &pixels)?;
        }
        (n, _) => {
            let bgr = msg.encoding.starts_with("bgr");
            let mut pixels = Vec::with_capacity(w * h * 3);
            for px in rows.flat_map(|r| r.chunks_exact(n)) {
                if bgr {
                    pixels.extend_from_slice(&[px[2], px[1], px[0]]);
                } else {
                    pixels.extend_from_slice(&px[..3]);
                }
            }
            crate::imageio::save_png_rgb(&path, width, height, &pixels)?;
        }
    }
    Ok(Ok(format!("images/{frame_id}.png")))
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
