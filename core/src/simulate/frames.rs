//! The frames of a simulated run: one per camera per shot, with ground truth,
//! odometry and coarse estimates ([`push_frames`]); rendered through the lens in
//! parallel and written ([`render_frames`]); and the survey's tables beside them
//! ([`write_tables`]).

use super::mine::Leg;
use super::render::{self, Exposure, RayTable, Scene};
use super::{ImageFormat, Run, Shot, SimConfig, SimError, SimTruth, mine, round_pose, round_to};
use crate::camera::Camera;
use crate::error::Result;
use crate::geometry::{Pose2, wrap_angle};
use crate::rng::Rng;
use crate::survey::{Frame, Role, SurveyData};
use rayon::prelude::*;
use std::path::Path;

/// The frames of one capture run.
pub(super) struct Capture<'a> {
    pub(super) run: &'a Run,
    pub(super) legs: &'a [Leg],
    pub(super) shots: &'a [Shot],
    /// Coarse-estimate sigmas (axial, traverse, heading) where the frames get
    /// `coarse_*` columns.
    pub(super) coarse_sigma: Option<[f64; 3]>,
    /// Number of the first shot in frame ids (`r00040`).
    pub(super) first_index: usize,
    /// Put before the frame ids (`d2` makes `d2r00000`): a later run's frames are told
    /// from the first run's.
    pub(super) id_prefix: &'a str,
}

/// A frame to render: its index, true `world_from_vehicle` and level.
pub(super) type RenderJob = (usize, Pose2, &'static str);

/// Appends one frame per camera per shot, with ground truth, odometry and (where
/// asked) a coarse estimate drawn around the truth.
pub(super) fn push_frames(
    frames: &mut Vec<Frame>,
    jobs: &mut Vec<RenderJob>,
    capture: &Capture,
    cams: &[Camera],
    config: &SimConfig,
    coarse_rng: &mut Rng,
) {
    let ext = match config.image_format {
        ImageFormat::Png => "png",
        ImageFormat::Jpeg => "jpg",
    };
    let run = capture.run;
    for (k, shot) in capture.shots.iter().enumerate() {
        let k = k + capture.first_index;
        let i = shot.run_sample;
        let gt = run.poses[i].normalized();
        let level = capture.legs[run.samples[i].leg]
            .level
            .unwrap_or(mine::LEVEL_UPPER);
        let coarse = capture.coarse_sigma.map(|sigma| {
            let (axial, traverse) = (coarse_rng.gauss(sigma[0]), coarse_rng.gauss(sigma[1]));
            let [dx, dy] = gt.rotate([axial, traverse]);
            let pose = Pose2::new(
                gt.x + dx,
                gt.y + dy,
                wrap_angle(gt.theta + coarse_rng.gauss(sigma[2])),
            );
            (pose, sigma)
        });
        for (c, cam) in cams.iter().enumerate() {
            let prefix = if shot.role == Role::Reference {
                "r"
            } else {
                "q"
            };
            let frame_id = if cams.len() == 1 {
                format!("{}{prefix}{k:05}", capture.id_prefix)
            } else {
                format!("{}{prefix}{k:05}_{}", capture.id_prefix, cam.id)
            };
            jobs.push((frames.len(), gt, level));
            frames.push(Frame {
                image: format!("images/{frame_id}.{ext}"),
                frame_id,
                time_s: round_to(run.times[i], 1e-3),
                camera: c,
                role: shot.role,
                level: Some(level.to_string()),
                odom: Some(round_pose(run.odom[i])),
                surveyed: None,
                coarse: coarse.map(|(p, _)| round_pose(p)),
                coarse_sigma: coarse.map(|(_, sigma)| crate::survey::CoarseSigma {
                    axial_m: sigma[0],
                    traverse_m: sigma[1],
                    theta_rad: sigma[2],
                }),
                gt: Some(round_pose(gt)),
            });
        }
    }
}

/// Renders every frame in parallel (each with its own noise stream) and writes its
/// image; `exposures` are the reference and the query runs' lighting.
#[allow(clippy::too_many_arguments)]
pub(super) fn render_frames(
    config: &SimConfig,
    cams: &[Camera],
    data: &SurveyData,
    jobs: &[RenderJob],
    scenes: &[(&str, Scene)],
    exposures: &[Exposure; 2],
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<()> {
    let ray_tables: Vec<RayTable> = cams.iter().map(RayTable::new).collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let total = jobs.len();
    jobs.par_iter()
        .try_for_each(|&(fi, world_from_vehicle, level)| -> Result<()> {
            let frame = &data.frames[fi];
            let camera = &cams[frame.camera];
            let scene = &scenes
                .iter()
                .find(|(l, _)| *l == level)
                .unwrap_or(&scenes[0])
                .1;
            let exposure = if frame.role == Role::Reference {
                &exposures[0]
            } else {
                &exposures[1]
            };
            let mut noise = Rng::derive(config.seed, 1000 + fi as u64);
            let pixels = render::render_frame(
                camera,
                &ray_tables[frame.camera],
                scene,
                &world_from_vehicle,
                exposure,
                &mut noise,
            );
            let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
            let path = out.join(&frame.image);
            match config.image_format {
                ImageFormat::Png => crate::imageio::save_png_u8(&path, w, h, &pixels)?,
                ImageFormat::Jpeg => {
                    crate::imageio::save_jpeg_u8(&path, w, h, &pixels, config.jpeg_quality)?
                }
            }
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
            Ok(())
        })
}

/// Writes the survey's tables and `simulation.json` into `out`, with its `images/`
/// folder ready for the frames.
pub(super) fn write_tables(
    out: &Path,
    data: &SurveyData,
    truth: &SimTruth,
) -> std::result::Result<(), SimError> {
    crate::io::create_dir_all(&out.join("images"))?;
    data.write(out)?;
    let truth_json = serde_json::to_string_pretty(truth)
        .map_err(|e| SimError::Config(format!("cannot serialise the simulation's truth: {e}")))?
        + "\n";
    crate::io::write_atomic(&out.join("simulation.json"), truth_json.as_bytes())?;
    Ok(())
}
