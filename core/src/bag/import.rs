//! A bag to a survey log (spec 3.1), in two streaming passes. The first reads the
//! small messages (camera info, odometry, ground truth, `/tf_static`) and only the
//! header of each image; the second interpolates the odometry at each image's stamp,
//! keeps a keyframe every `keyframe_m` metres or `keyframe_rad` radians of travel, and
//! writes it. Memory holds the odometry and one image, whatever the bag's length.
//! Whatever is left out is reported with its topic and stamp.

use super::cdr::{self, Stamp, Transform};
use super::images::{write_compressed, write_raw};
use super::sensors::{Track, camera_from_info, mount_from_tf, planar};
use super::storage::{self, RawMessage, ReadEnd};
use super::{Bag, BagError, Topic};
use crate::geometry::{Pose2, wrap_angle};
use crate::survey::{Frame, Manifest, Role, SurveyData};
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
