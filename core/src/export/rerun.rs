//! A Rerun recording of a survey's map and localisation: the mosaic layers as textured
//! quads in world space, trajectories and frame footprints, the pose graph with each
//! scan's node probabilities, the access points, and every refinement (query image,
//! coarse / refined / ground-truth poses, confidence, score surface) on the `frame`
//! (query index) and `time` (seconds) timelines.
//!
//! Entity paths (documented in `docs/src/formats/exports.md`):
//! `world/<level>/{mosaic,validity,weight}`, `world/trajectory/{anchored,odometry}`,
//! `world/footprints`, `world/graph/{nodes,edges}`, `world/wifi/{best_node,truth}`,
//! `world/access_points`, `world/queries/{coarse,refined,gt}`, `queries/image`,
//! `queries/surface`, `queries/confidence`, `queries/error_m`, `wifi/scan`.

use crate::anchors::ReferencePoses;
use crate::geometry::Pose2;
use crate::pipeline::QueryResult;
use crate::refine::RefineMap;
use crate::survey::{Role, Survey};
use crate::wifi::RssiReport;
use rr::RecordingStream;
use std::collections::BTreeMap;

/// The Rerun types used here, from the SDK crates the `rerun` umbrella crate re-exports.
mod rr {
    pub use re_sdk::{RecordingStream, RecordingStreamBuilder, RecordingStreamError};
    pub use re_sdk_types::archetypes::*;
    pub use re_sdk_types::components::*;
    // Both glob imports have one; the archetype is the one logged.
    pub use re_sdk_types::archetypes::ViewCoordinates;
}

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    #[error("rerun: {0}")]
    Stream(rr::RecordingStreamError),
    #[error("rerun: {0}")]
    Flush(String),
}

// The errors carry their cause in their message, not as a source, so a chain printed
// in full says it once.
impl From<rr::RecordingStreamError> for RerunError {
    fn from(e: rr::RecordingStreamError) -> Self {
        RerunError::Stream(e)
    }
}

/// What goes into a recording.
pub struct RecordingInput<'a> {
    pub survey: &'a Survey,
    pub poses: &'a ReferencePoses,
    pub map: &'a RefineMap,
    pub rssi: Option<&'a RssiReport>,
    pub results: &'a [QueryResult],
    /// Per result (same order), the refinement's score surface at its best heading:
    /// `(width, height, scores)`, lower is better.
    pub surfaces: &'a [Option<(usize, usize, Vec<f32>)>],
}

/// Entity path of a level.
pub fn level_path(level: &Option<String>) -> String {
    match level {
        Some(l) => format!("world/{}", sanitise(l)),
        None => "world/level".into(),
    }
}

fn sanitise(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Where a level is drawn: its back (the ceiling the mosaic shows) and, the camera's
/// ceiling distance below it, the camera (trajectories, queries).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelHeight {
    pub ceiling: f32,
    pub camera: f32,
}

/// Each level's heights. The ceiling is the median `z_max` of the galleries the
/// level's frames drove (`galleries.csv`, by where the solved frames are); where no
/// gallery tells it, levels stack 20 m apart below the first in the survey's order.
/// Nodes and access points keep their own heights.
pub fn level_heights(
    survey: &Survey,
    poses: &ReferencePoses,
) -> BTreeMap<Option<String>, LevelHeight> {
    let gallery_levels = crate::survey::gallery_levels(survey, &poses.world_from_vehicle);
    let levels = survey.levels();
    levels
        .iter()
        .enumerate()
        .map(|(index, level)| {
            let distance = survey
                .frames
                .iter()
                .find(|f| &f.level == level)
                .map_or(0.0, |f| survey.camera(f).ceiling_distance_m);
            let mut backs: Vec<f64> = survey
                .galleries
                .iter()
                .filter(|g| gallery_levels.get(&g.gallery) == Some(level) && level.is_some())
                .map(|g| g.z_max)
                .filter(|z| z.is_finite())
                .collect();
            backs.sort_by(f64::total_cmp);
            let height = match backs.get(backs.len() / 2) {
                Some(&ceiling) => LevelHeight {
                    ceiling: ceiling as f32,
                    camera: (ceiling - distance) as f32,
                },
                None => LevelHeight {
                    ceiling: (-20.0 * index as f64 + distance) as f32,
                    camera: -20.0 * index as f32,
                },
            };
            (level.clone(), height)
        })
        .collect()
}

/// The largest texture side the viewer is sent; a larger layer goes in several tiles.
const MAX_TEXTURE_PX: usize = 2048;

/// One layer tile at full resolution: its pixels (`channels` per pixel, row-major)
/// from `pixel(index into the level)`.
fn texture(
    width: usize,
    cols: std::ops::Range<usize>,
    rows: std::ops::Range<usize>,
    channels: usize,
    pixel: &dyn Fn(usize, &mut Vec<u8>),
) -> Vec<u8> {
    let mut out = Vec::with_capacity(cols.len() * rows.len() * channels);
    for row in rows {
        for col in cols.clone() {
            pixel(row * width + col, &mut out);
        }
    }
    out
}

/// Writes the recording to `rec`.
/// Records `input`; returns what had to be left out (a query image that no longer
/// decodes), each with its reason.
pub fn record(rec: &RecordingStream, input: &RecordingInput) -> Result<Vec<String>, RerunError> {
    let mut left_out = Vec::new();
    let survey = input.survey;
    let r = input.map.resolution_m;
    rec.log_static("world", &rr::ViewCoordinates::RIGHT_HAND_Z_UP())?;

    // Mosaic layers as textured quads on the level's back, seen from below, at full
    // resolution (tiles of at most 2048 texels a side where a level is larger): the
    // mosaic and the validity single-channel, the weight in its colour map. The map is
    // north up as the camera's mosaic is; its validity also shows where the mosaic
    // (grey, 0 where unmapped) holds a value.
    let heights = level_heights(survey, input.poses);
    for level in &input.map.levels {
        let layers = &level.layers;
        let (w, h) = (layers.width as usize, layers.height as usize);
        if w == 0 || h == 0 {
            continue;
        }
        let path = level_path(&level.level);
        let z = heights.get(&level.level).map_or(0.0, |h| h.ceiling);
        let x0 = level.c0 as f64 * r;
        let y_top = -(level.q0 as f64) * r;
        let wmax = crate::map::weight_scale_max(&layers.w, &layers.v).max(1.0);
        type PixelFn<'f> = Box<dyn Fn(usize, &mut Vec<u8>) + 'f>;
        let textures: [(
            &str,
            f32,
            re_sdk_types::datatypes::ColorModel,
            usize,
            PixelFn,
        ); 3] = [
            (
                "mosaic",
                0.0,
                re_sdk_types::datatypes::ColorModel::L,
                1,
                Box::new(|i, out| out.push(if layers.v[i] != 0 { layers.m[i] } else { 0 })),
            ),
            (
                "validity",
                -0.01,
                re_sdk_types::datatypes::ColorModel::L,
                1,
                Box::new(|i, out| out.push(if layers.v[i] != 0 { 255 } else { 0 })),
            ),
            (
                "weight",
                -0.02,
                re_sdk_types::datatypes::ColorModel::RGBA,
                4,
                Box::new(move |i, out| {
                    if layers.v[i] == 0 {
                        out.extend_from_slice(&[0, 0, 0, 0]);
                    } else {
                        let [a, b, c] = crate::colormap::viridis(layers.w[i] as f64 / wmax);
                        out.extend_from_slice(&[a, b, c, 255]);
                    }
                }),
            ),
        ];
        let (tiles_x, tiles_y) = (w.div_ceil(MAX_TEXTURE_PX), h.div_ceil(MAX_TEXTURE_PX));
        for (name, dz, model, channels, pixel) in &textures {
            for ty in 0..tiles_y {
                for tx in 0..tiles_x {
                    let cols = tx * MAX_TEXTURE_PX..((tx + 1) * MAX_TEXTURE_PX).min(w);
                    let rows = ty * MAX_TEXTURE_PX..((ty + 1) * MAX_TEXTURE_PX).min(h);
                    let (xa, xb) = (x0 + cols.start as f64 * r, x0 + cols.end as f64 * r);
                    let (ya, yb) = (y_top - rows.start as f64 * r, y_top - rows.end as f64 * r);
                    let size = [cols.len() as u32, rows.len() as u32];
                    let bytes = texture(w, cols, rows, *channels, pixel.as_ref());
                    let zz = z + dz;
                    let (xa, xb, ya, yb) = (xa as f32, xb as f32, ya as f32, yb as f32);
                    let mesh =
                        rr::Mesh3D::new([[xa, ya, zz], [xb, ya, zz], [xb, yb, zz], [xa, yb, zz]])
                            .with_triangle_indices([[0, 1, 2], [0, 2, 3]])
                            .with_vertex_texcoords([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
                            .with_albedo_texture_image(rr::Image::from_color_model_and_bytes(
                                bytes,
                                size,
                                *model,
                                re_sdk_types::datatypes::ChannelDatatype::U8,
                            ));
                    let entity = if tiles_x * tiles_y == 1 {
                        format!("{path}/{name}")
                    } else {
                        format!("{path}/{name}/{tx}_{ty}")
                    };
                    rec.log_static(entity, &mesh)?;
                }
            }
        }
    }

    // Trajectories and footprints, per level.
    let levels = survey.levels();
    let mut anchored: Vec<Vec<[f32; 3]>> = Vec::new();
    let mut odometry: Vec<Vec<[f32; 3]>> = Vec::new();
    let mut footprints: Vec<Vec<[f32; 3]>> = Vec::new();
    for level in &levels {
        let z = heights.get(level).map_or(0.0, |h| h.camera);
        // Footprints on the back, just below the mosaic.
        let z_back = heights.get(level).map_or(0.0, |h| h.ceiling) - 0.03;
        let mut frames: Vec<usize> = (0..survey.frames.len())
            .filter(|&i| {
                survey.frames[i].role == Role::Reference && &survey.frames[i].level == level
            })
            .collect();
        frames.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
        let mut strip: Vec<[f32; 3]> = Vec::new();
        let mut last: Option<Pose2> = None;
        for &i in &frames {
            let Some(p) = input.poses.world_from_vehicle.get(i).copied().flatten() else {
                continue;
            };
            if last.is_some_and(|l| l.distance(&p) > 3.0) {
                anchored.push(std::mem::take(&mut strip));
            }
            strip.push([p.x as f32, p.y as f32, z]);
            last = Some(p);
            let f = &survey.frames[i];
            let cam = survey.camera(f);
            let (cw, ch) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
            let corners: Vec<[f32; 3]> = [[0.0, 0.0], [cw, 0.0], [cw, ch], [0.0, ch], [0.0, 0.0]]
                .iter()
                .filter_map(|px| cam.pixel_to_world(&p, *px))
                .map(|q| [q[0] as f32, q[1] as f32, z_back])
                .collect();
            if corners.len() == 5 {
                footprints.push(corners);
            }
        }
        anchored.push(strip);
        odometry.push(
            frames
                .iter()
                .filter_map(|&i| survey.frames[i].odom)
                .map(|o| [o.x as f32, o.y as f32, z])
                .collect(),
        );
    }
    rec.log_static(
        "world/trajectory/anchored",
        &rr::LineStrips3D::new(anchored.into_iter().filter(|s| s.len() > 1))
            .with_colors([rr::Color::from_rgb(80, 200, 230)]),
    )?;
    rec.log_static(
        "world/trajectory/odometry",
        &rr::LineStrips3D::new(odometry.into_iter().filter(|s| s.len() > 1))
            .with_colors([rr::Color::from_rgb(150, 150, 150)]),
    )?;
    rec.log_static(
        "world/footprints",
        &rr::LineStrips3D::new(footprints)
            .with_colors([rr::Color::from_unmultiplied_rgba(120, 200, 255, 90)]),
    )?;

    // Pose graph and access points.
    if let Some(graph) = &survey.graph {
        let positions: Vec<[f32; 3]> = graph
            .nodes
            .iter()
            .map(|n| n.position.map(|v| v as f32))
            .collect();
        rec.log_static(
            "world/graph/nodes",
            &rr::Points3D::new(positions.clone())
                .with_labels(graph.nodes.iter().map(|n| n.node_id.clone()))
                .with_radii([0.15]),
        )?;
        rec.log_static(
            "world/graph/edges",
            &rr::LineStrips3D::new(
                graph
                    .edges
                    .iter()
                    .filter_map(|&(a, b)| Some(vec![*positions.get(a)?, *positions.get(b)?])),
            ),
        )?;
        if let Some(report) = input.rssi {
            for s in &report.scans {
                let l = &s.likelihood;
                rec.set_duration_secs("time", l.time_s);
                let max = l
                    .probability
                    .iter()
                    .flatten()
                    .fold(0.0f64, |a, b| a.max(*b));
                let colours: Vec<rr::Color> = l
                    .probability
                    .iter()
                    .map(|p| match p {
                        Some(p) if max > 0.0 => {
                            let [a, b, c] = crate::colormap::viridis(p / max);
                            rr::Color::from_rgb(a, b, c)
                        }
                        _ => rr::Color::from_rgb(90, 90, 90),
                    })
                    .collect();
                rec.log(
                    "world/graph/nodes",
                    &rr::Points3D::update_fields().with_colors(colours),
                )?;
                let text = match (&l.failure, l.best_node.and_then(|b| graph.nodes.get(b))) {
                    (Some(f), _) => format!("failed: {f}"),
                    (None, Some(n)) => format!(
                        "best node {} of {} candidates, {} known and {} unknown APs",
                        n.node_id,
                        l.candidates,
                        l.known_aps,
                        l.unknown_bssids.len()
                    ),
                    (None, None) => "no best node".into(),
                };
                rec.log("wifi/scan", &rr::TextLog::new(text))?;
                if let Some(n) = l.best_node.and_then(|b| positions.get(b)) {
                    rec.log(
                        "world/wifi/best_node",
                        &rr::Points3D::new([*n])
                            .with_radii([0.4])
                            .with_colors([rr::Color::from_rgb(255, 255, 255)]),
                    )?;
                }
                if let Some(g) = s.gt {
                    rec.log(
                        "world/wifi/truth",
                        &rr::Points3D::new([g.map(|v| v as f32)])
                            .with_radii([0.25])
                            .with_colors([rr::Color::from_rgb(255, 90, 90)]),
                    )?;
                }
            }
            rec.reset_time();
        }
    }
    if !survey.access_points.is_empty() {
        rec.log_static(
            "world/access_points",
            &rr::Points3D::new(
                survey
                    .access_points
                    .iter()
                    .map(|a| a.position.map(|v| v as f32)),
            )
            .with_labels(survey.access_points.iter().map(|a| a.bssid.clone()))
            .with_colors([rr::Color::from_rgb(255, 190, 60)])
            .with_radii([0.3]),
        )?;
    }

    // Refinements, one per query, on the `frame` and `time` timelines.
    for (k, result) in input.results.iter().enumerate() {
        let Some(frame) = survey.frames.iter().find(|f| f.frame_id == result.frame_id) else {
            continue;
        };
        rec.set_time_sequence("frame", k as i64);
        rec.set_duration_secs("time", frame.time_s);
        let z = heights.get(&frame.level).map_or(0.0, |h| h.camera) - 0.2;
        let pose_arrow = |p: Pose2| {
            (
                [p.x as f32, p.y as f32, z],
                [
                    (p.theta.cos() * 0.6) as f32,
                    (p.theta.sin() * 0.6) as f32,
                    0.0,
                ],
            )
        };
        let mut poses = vec![
            (
                "coarse",
                Some(result.coarse),
                rr::Color::from_rgb(255, 150, 60),
            ),
            (
                "refined",
                Some(result.refined),
                if result.applied {
                    rr::Color::from_rgb(90, 220, 110)
                } else {
                    rr::Color::from_rgb(235, 70, 70)
                },
            ),
        ];
        poses.push(("gt", result.gt, rr::Color::from_rgb(255, 255, 255)));
        for (name, p, colour) in poses {
            let Some(p) = p else { continue };
            let (origin, vector) = pose_arrow(p);
            rec.log(
                format!("world/queries/{name}"),
                &rr::Arrows3D::from_vectors([vector])
                    .with_origins([origin])
                    .with_colors([colour])
                    .with_labels([result.frame_id.clone()]),
            )?;
        }
        rec.log(
            "queries/confidence",
            &rr::Scalars::single(result.confidence),
        )?;
        if let Some(e) = result.error_m() {
            rec.log("queries/error_m", &rr::Scalars::single(e))?;
        }
        match crate::imageio::load_gray(&survey.image_path(frame)) {
            Ok(image) => {
                let bytes: Vec<u8> = image.data.iter().map(|v| (v >> 8) as u8).collect();
                rec.log(
                    "queries/image",
                    &rr::Image::from_l8(bytes, [image.width, image.height]),
                )?;
            }
            Err(e) => left_out.push(format!("the image of query {}: {e}", result.frame_id)),
        }
        if let Some(Some((w, h, scores))) = input.surfaces.get(k) {
            let finite: Vec<f32> = scores.iter().copied().filter(|v| v.is_finite()).collect();
            let lo = finite.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let span = (hi - lo).max(1e-6);
            let mut rgb = Vec::with_capacity(w * h * 3);
            for v in scores {
                let c = if v.is_finite() {
                    crate::colormap::viridis(1.0 - ((v - lo) / span) as f64)
                } else {
                    [30, 30, 30]
                };
                rgb.extend_from_slice(&c);
            }
            rec.log(
                "queries/surface",
                &rr::Image::from_rgb24(rgb, [*w as u32, *h as u32]),
            )?;
        }
    }
    rec.flush_blocking()
        .map_err(|e| RerunError::Flush(e.to_string()))?;
    Ok(left_out)
}

/// Writes a recording to an `.rrd` file: to a temporary file beside it, renamed over
/// it once complete, so a failed export leaves a previous file intact.
pub fn save_rrd(path: &std::path::Path, input: &RecordingInput) -> Result<Vec<String>, RerunError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = std::path::PathBuf::from(tmp);
    let rec = rr::RecordingStreamBuilder::new("timtam").save(&tmp)?;
    let recorded = record(&rec, input);
    drop(rec);
    match recorded {
        Ok(left_out) => {
            std::fs::rename(&tmp, path)
                .map_err(|e| RerunError::Flush(format!("{}: {e}", path.display())))?;
            Ok(left_out)
        }
        Err(e) => {
            // The partial file is scratch; the recording's error is the one to report.
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Streams a recording to a running Rerun viewer (its default gRPC address).
pub fn stream_to_viewer(input: &RecordingInput) -> Result<Vec<String>, RerunError> {
    let rec = rr::RecordingStreamBuilder::new("timtam").connect_grpc()?;
    record(&rec, input)
}

/// Where a survey's recording goes.
pub enum Sink<'a> {
    File(&'a std::path::Path),
    Viewer,
}

/// What a survey export did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExportSummary {
    pub levels: usize,
    pub reference_frames: usize,
    pub queries: usize,
    pub scans: usize,
    /// What the recording lacks, each with the reason (a query's score surface or
    /// image, the Wi-Fi likelihoods of a survey without a pose graph).
    pub left_out: Vec<String>,
}

/// Why a survey export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Job(#[from] crate::pipeline::JobError),
    #[error("reading the mosaic: {0}")]
    Mosaic(std::io::Error),
    #[error(transparent)]
    Rerun(#[from] RerunError),
}

impl From<std::io::Error> for ExportError {
    fn from(e: std::io::Error) -> Self {
        ExportError::Mosaic(e)
    }
}

/// Builds the map, refines the queries (coarse estimates from the survey, simulated with
/// `noise` where absent), localises the scans, and records it all.
pub fn export_survey(
    survey: &Survey,
    params: &crate::params::Params,
    noise: &crate::evaluate::CoarseNoise,
    sink: Sink,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<ExportSummary, ExportError> {
    let (mut built, poses) = crate::pipeline::build_in_memory(survey, params, &mut |_| {}, cancel)?;
    let reference_frames = built.frames_used;
    let map = RefineMap::from_built(&mut built, params.mosaic.resolution_m)?;
    let (results, _) = crate::pipeline::refine_queries(
        survey,
        &map,
        params,
        &crate::pipeline::CoarseSource::Survey(noise, Default::default()),
        &|_, _| {},
        cancel,
    )?;
    let mut surfaces: Vec<Option<(usize, usize, Vec<f32>)>> = Vec::with_capacity(results.len());
    let mut unsurfaced: Vec<String> = Vec::new();
    for r in &results {
        match crate::pipeline::refine_again(survey, &map, params, r) {
            Ok(refinement) => {
                let s = refinement.surface;
                surfaces.push(
                    s.best
                        .and_then(|(slice, _, _)| s.slices.get(slice))
                        .map(|slice| (s.nx, s.ny, slice.scores.clone())),
                );
            }
            Err(e) => {
                unsurfaced.push(format!("{}: {e}", r.frame_id));
                surfaces.push(None);
            }
        }
    }
    let rssi = match crate::wifi::localise_survey(survey, &params.wifi) {
        Ok(r) => Some(r),
        Err(e) => {
            unsurfaced.push(format!("the Wi-Fi likelihoods: {e}"));
            None
        }
    };
    let input = RecordingInput {
        survey,
        poses: &poses,
        map: &map,
        rssi: rssi.as_ref(),
        results: &results,
        surfaces: &surfaces,
    };
    let mut left_out = unsurfaced;
    left_out.extend(match sink {
        Sink::File(path) => save_rrd(path, &input)?,
        Sink::Viewer => stream_to_viewer(&input)?,
    });
    Ok(ExportSummary {
        levels: map.levels.len(),
        reference_frames,
        queries: results.len(),
        scans: rssi.map(|r| r.scans.len()).unwrap_or(0),
        left_out,
    })
}
