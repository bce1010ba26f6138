//! A Rerun recording of a survey's map and localisation: the mosaic layers as textured
//! quads in world space, trajectories and frame footprints, the pose graph with each
//! scan's node probabilities, the access points, and every refinement (query image,
//! coarse / refined / ground-truth poses, confidence, score surface) on the `frame`
//! (query index) and `time` (seconds) timelines.
//!
//! Entity paths (documented in `docs/src/formats/exports.md`):
//! `world/<level>/{mosaic,validity,weight}` (laid on the back's relief where the map has
//! one, with `world/<level>/relief`, the relief coloured by height, and its legend
//! `world/<level>/relief_legend`), `world/trajectory/{anchored,odometry}`,
//! `world/footprints`, `world/graph/{nodes,edges}`, `world/wifi/{best_node,truth}`,
//! `world/access_points`, `world/queries/{coarse,refined,gt}`, `queries/image`,
//! `queries/surface`, `queries/confidence`, `queries/error_m`, `wifi/scan`.

use crate::anchors::ReferencePoses;
use crate::geometry::Pose2;
use crate::pipeline::QueryResult;
use crate::refine::RefineMap;
use crate::relief::Relief;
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

/// A layer tile's mesh in world space: each vertex's place and its height over the
/// level's plane, the texture's coordinates at them, and the triangles; the same for
/// every layer drawn at the tile, each at its own height ([`TileSurface::positions`]).
struct TileSurface {
    xy: Vec<[f32; 2]>,
    heights_m: Vec<f64>,
    texcoords: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
}

impl TileSurface {
    /// The vertices with the plane at height `z`.
    fn positions(&self, z: f32) -> Vec<[f32; 3]> {
        self.xy
            .iter()
            .zip(&self.heights_m)
            .map(|(&[x, y], &h)| [x, y, (z as f64 + h) as f32])
            .collect()
    }
}

/// The most vertices a tile's surface has along each side.
const MAX_SURFACE_SEGMENTS: usize = 256;

/// The tile `[x0, x1] × [y0, y1]` (world metres; `y1` the far row): a flat
/// quad where the level has no relief, else a grid at the relief's cell size (at most
/// [`MAX_SURFACE_SEGMENTS`] a side) raised by the back's height at each vertex, so the
/// mosaic is drawn on the surface it was projected onto (cells not estimated stay on
/// the plane).
fn tile_surface(x: [f64; 2], y: [f64; 2], relief: Option<&Relief>) -> TileSurface {
    let segments = |extent: f64, cell_m: f64| {
        ((extent.abs() / cell_m).ceil() as usize).clamp(1, MAX_SURFACE_SEGMENTS)
    };
    let (nx, ny) = match relief {
        Some(r) => (
            segments(x[1] - x[0], r.cell_m),
            segments(y[1] - y[0], r.cell_m),
        ),
        None => (1, 1),
    };
    let mut xy = Vec::with_capacity((nx + 1) * (ny + 1));
    let mut heights_m = Vec::with_capacity((nx + 1) * (ny + 1));
    let mut texcoords = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        let v = j as f64 / ny as f64;
        let wy = y[0] + v * (y[1] - y[0]);
        for i in 0..=nx {
            let u = i as f64 / nx as f64;
            let wx = x[0] + u * (x[1] - x[0]);
            xy.push([wx as f32, wy as f32]);
            heights_m.push(relief.map_or(0.0, |r| r.height_at([wx, wy])));
            texcoords.push([u as f32, v as f32]);
        }
    }
    let mut triangles = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let a = (j * (nx + 1) + i) as u32;
            let (b, c, d) = (a + 1, a + nx as u32 + 2, a + nx as u32 + 1);
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    TileSurface {
        xy,
        heights_m,
        texcoords,
        triangles,
    }
}

/// The relief as a surface coloured by height: a vertex at every estimated cell's centre
/// (every `k`-th cell where there would be more than [`MAX_RELIEF_VERTICES`]) raised by
/// its height over `z`, in the diverging colour map over `±range_m`.
struct ReliefSurface {
    positions: Vec<[f32; 3]>,
    colors: Vec<[u8; 4]>,
    triangles: Vec<[u32; 3]>,
    /// The height shown at either end of the colour map: the 99th percentile of the
    /// heights' magnitude, in whole millimetres, at least 1 mm.
    range_m: f64,
}

const MAX_RELIEF_VERTICES: usize = 1_000_000;

fn relief_surface(relief: &Relief, z: f32) -> Option<ReliefSurface> {
    let mut magnitudes: Vec<f64> = relief.estimated_heights().map(f64::abs).collect();
    if magnitudes.is_empty() {
        return None;
    }
    magnitudes.sort_by(f64::total_cmp);
    let p99 = magnitudes[(magnitudes.len() - 1) * 99 / 100];
    let range_m = ((p99 * 1e3).ceil() / 1e3).max(0.001);
    let k = (((relief.width * relief.height) as f64 / MAX_RELIEF_VERTICES as f64)
        .sqrt()
        .ceil() as usize)
        .max(1);
    let (nx, ny) = (relief.width.div_ceil(k), relief.height.div_ceil(k));
    let mut index = vec![u32::MAX; nx * ny];
    let mut positions = Vec::new();
    let mut colors = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let h = relief.heights_m[j * k * relief.width + i * k];
            if h.is_finite() {
                let [x, y] = relief.cell_centre(i * k, j * k);
                index[j * nx + i] = positions.len() as u32;
                positions.push([x as f32, y as f32, z + h]);
                let [r, g, b] = crate::colormap::diverging(h as f64 / range_m);
                colors.push([r, g, b, 255]);
            }
        }
    }
    let mut triangles = Vec::new();
    for j in 0..ny.saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            let at = |di: usize, dj: usize| index[(j + dj) * nx + i + di];
            let (a, b, c, d) = (at(0, 0), at(1, 0), at(1, 1), at(0, 1));
            for t in [[a, b, c], [a, c, d]] {
                if t.iter().all(|&v| v != u32::MAX) {
                    triangles.push(t);
                }
            }
        }
    }
    Some(ReliefSurface {
        positions,
        colors,
        triangles,
        range_m,
    })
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
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let cols = tx * MAX_TEXTURE_PX..((tx + 1) * MAX_TEXTURE_PX).min(w);
                let rows = ty * MAX_TEXTURE_PX..((ty + 1) * MAX_TEXTURE_PX).min(h);
                let (xa, xb) = (x0 + cols.start as f64 * r, x0 + cols.end as f64 * r);
                let (ya, yb) = (y_top - rows.start as f64 * r, y_top - rows.end as f64 * r);
                let size = [cols.len() as u32, rows.len() as u32];
                let surface = tile_surface([xa, xb], [ya, yb], level.relief.as_deref());
                for (name, dz, model, channels, pixel) in &textures {
                    let bytes = texture(w, cols.clone(), rows.clone(), *channels, pixel.as_ref());
                    let mesh = rr::Mesh3D::new(surface.positions(z + dz))
                        .with_triangle_indices(surface.triangles.clone())
                        .with_vertex_texcoords(surface.texcoords.clone())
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
        if let Some(relief) = level.relief.as_deref()
            && let Some(surface) = relief_surface(relief, z - 0.04)
        {
            let mesh = rr::Mesh3D::new(surface.positions)
                .with_triangle_indices(surface.triangles)
                .with_vertex_colors(surface.colors);
            rec.log_static(format!("{path}/relief"), &mesh)?;
            let legend = format!(
                "The back's height over the level's plane: blue {:.0} mm below, white on it, \
                 red {:.0} mm above (and beyond). Cells not estimated have no surface.",
                surface.range_m * 1e3,
                surface.range_m * 1e3
            );
            rec.log_static(
                format!("{path}/relief_legend"),
                &rr::TextDocument::new(legend),
            )?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2 m × 1 m relief on 10 cm cells: a ridge 3 cm high along x = 1 m, its last
    /// column not estimated.
    fn ridge() -> Relief {
        let mut relief = Relief::covering(0.1, [0.0, -1.0, 2.0, 0.0], 1_000_000).unwrap();
        for j in 0..relief.height {
            for i in 0..relief.width {
                let [x, _] = relief.cell_centre(i, j);
                relief.heights_m[j * relief.width + i] = if i + 1 == relief.width {
                    f32::NAN
                } else {
                    (0.03 * (-(x - 1.0).powi(2) / 0.1).exp()) as f32
                };
            }
        }
        relief
    }

    #[test]
    fn a_tile_without_relief_is_one_flat_quad() {
        let s = tile_surface([0.0, 2.0], [0.0, -1.0], None);
        assert_eq!(
            s.positions(5.0),
            [
                [0.0, 0.0, 5.0],
                [2.0, 0.0, 5.0],
                [0.0, -1.0, 5.0],
                [2.0, -1.0, 5.0]
            ]
        );
        assert_eq!(s.triangles, [[0, 1, 3], [0, 3, 2]]);
        assert_eq!(s.texcoords[3], [1.0, 1.0]);
    }

    #[test]
    fn a_tile_on_the_relief_follows_the_back() {
        let relief = ridge();
        let s = tile_surface([0.0, 2.0], [0.0, -1.0], Some(&relief));
        let positions = s.positions(5.0);
        // A vertex a cell apart: 21 × 11 of them, two triangles a cell.
        assert_eq!((positions.len(), s.triangles.len()), (21 * 11, 2 * 20 * 10));
        for (p, t) in positions.iter().zip(&s.texcoords) {
            let h = relief.height_at([p[0] as f64, p[1] as f64]);
            assert!((p[2] as f64 - 5.0 - h).abs() < 1e-5, "{p:?}");
            assert!((p[0] - 2.0 * t[0]).abs() < 1e-6 && (p[1] + t[1]).abs() < 1e-6);
        }
        let top = positions.iter().map(|p| p[2]).fold(f32::MIN, f32::max);
        assert!(top > 5.025, "{top}");
        assert!(
            s.triangles
                .iter()
                .flatten()
                .all(|&v| (v as usize) < positions.len())
        );
    }

    #[test]
    fn the_relief_surface_is_coloured_by_height_and_left_open_where_not_estimated() {
        let relief = ridge();
        let s = relief_surface(&relief, 5.0).unwrap();
        // The last column is not estimated: 19 × 10 cells between the 20 × 10 vertices.
        assert_eq!(
            (s.positions.len(), s.triangles.len()),
            (19 * 10, 2 * 18 * 9)
        );
        assert_eq!(s.range_m, 0.03);
        let (ridge_at, flat_at) = (
            s.positions
                .iter()
                .position(|p| (p[0] - 1.05).abs() < 1e-4)
                .unwrap(),
            s.positions
                .iter()
                .position(|p| (p[0] - 0.05).abs() < 1e-4)
                .unwrap(),
        );
        assert!(s.positions[ridge_at][2] > 5.025);
        // Red on the ridge, white away from it.
        assert!(s.colors[ridge_at][0] > 150 && s.colors[ridge_at][2] < 100);
        assert!(s.colors[flat_at].iter().all(|&c| c > 240));
        let empty = Relief::covering(0.1, [0.0, -1.0, 2.0, 0.0], 1_000_000).unwrap();
        assert!(relief_surface(&empty, 5.0).is_none());
    }
}
