//! Writing a small MCAP bag from a survey (compressed images as their files' bytes,
//! CameraInfo, odometry at each image, ground truth, `/tf_static`) with Foxglove's
//! `mcap` writer: for the studio's tests and for trying the import without a vehicle.
//! The import itself is tested against bags from the ecosystem's Python writers.

use super::cdr::Writer;
use super::import::{CAMERA_INFO, COMPRESSED_IMAGE, ODOMETRY, TF_MESSAGE, TF_STATIC};
use crate::camera::Lens;
use crate::geometry::Pose2;
use crate::survey::{Role, Survey};
use std::collections::BTreeMap;
use std::path::Path;

/// Nanoseconds added to the survey's `time_s` for the bag's stamps.
pub const EPOCH_NS: i64 = 1_700_000_000_000_000_000;

fn odometry(stamp: i64, frame: &str, pose: Pose2) -> Vec<u8> {
    let mut w = Writer::default();
    w.header(stamp, frame).string("base_link");
    for v in [
        pose.x,
        pose.y,
        0.0,
        0.0,
        0.0,
        (pose.theta / 2.0).sin(),
        (pose.theta / 2.0).cos(),
    ] {
        w.f64(v);
    }
    for _ in 0..36 + 6 + 36 {
        w.f64(0.0);
    }
    w.data
}

/// Writes `survey`'s frames of `role` (first camera) as an MCAP bag at `out`.
pub fn write_mcap(survey: &Survey, role: Role, out: &Path) -> Result<(), String> {
    let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(file)).map_err(|e| e.to_string())?;
    let mut channel = |topic: &str, type_name: &str| -> Result<u16, String> {
        let schema = writer
            .add_schema(type_name, "ros2msg", b"")
            .map_err(|e| e.to_string())?;
        writer
            .add_channel(schema, topic, "cdr", &BTreeMap::new())
            .map_err(|e| e.to_string())
    };
    let images = channel("/camera/image/compressed", COMPRESSED_IMAGE)?;
    let info = channel("/camera/camera_info", CAMERA_INFO)?;
    let odom = channel("/odom", ODOMETRY)?;
    let gt = channel("/ground_truth", ODOMETRY)?;
    let tf = channel(TF_STATIC, TF_MESSAGE)?;
    let mut sequence = 0;
    let mut put = |writer: &mut mcap::Writer<_>, channel_id: u16, stamp: i64, data: &[u8]| {
        sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: stamp.max(0) as u64,
            publish_time: stamp.max(0) as u64,
        };
        writer
            .write_to_known_channel(&header, data)
            .map_err(|e| e.to_string())
    };
    let camera = survey
        .manifest
        .cameras
        .first()
        .ok_or("the survey has no camera")?;
    let m = camera.vehicle_from_camera;
    let mut w = Writer::default();
    w.u32(1)
        .header(EPOCH_NS, "base_link")
        .string("camera_optical");
    for v in [
        m.x,
        m.y,
        1.0,
        0.0,
        0.0,
        (m.theta / 2.0).sin(),
        (m.theta / 2.0).cos(),
    ] {
        w.f64(v);
    }
    put(&mut writer, tf, EPOCH_NS, &w.data)?;
    let k = &camera.intrinsics;
    let (model, d) = match k.lens {
        Lens::Pinhole(d) => ("plumb_bob", d.to_vec()),
        Lens::Fisheye(d) => ("equidistant", d.to_vec()),
    };
    let mut w = Writer::default();
    w.header(EPOCH_NS, "camera_optical")
        .u32(k.height)
        .u32(k.width)
        .string(model)
        .u32(d.len() as u32);
    let kk = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let p = [
        k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    for v in d.iter().chain(&kk).chain(&r).chain(&p) {
        w.f64(*v);
    }
    w.u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).u8(0);
    put(&mut writer, info, EPOCH_NS, &w.data)?;
    for f in survey
        .frames
        .iter()
        .filter(|f| f.role == role && f.camera == 0)
    {
        let (Some(pose), Ok(bytes)) = (f.odom, std::fs::read(survey.root.join(&f.image))) else {
            continue;
        };
        let stamp = EPOCH_NS + (f.time_s * 1e9).round() as i64;
        put(&mut writer, odom, stamp, &odometry(stamp, "odom", pose))?;
        if let Some(g) = f.gt {
            put(&mut writer, gt, stamp, &odometry(stamp, "map", g))?;
        }
        let format = if bytes.starts_with(&[0x89, b'P']) {
            "png"
        } else {
            "jpeg"
        };
        let mut w = Writer::default();
        w.header(stamp, "camera_optical")
            .string(format)
            .bytes(&bytes);
        put(&mut writer, images, stamp, &w.data)?;
    }
    writer.finish().map_err(|e| e.to_string())?;
    Ok(())
}
