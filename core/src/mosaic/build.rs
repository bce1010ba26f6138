//! The build pipeline: reference frames are decoded and preprocessed in parallel,
//! chunk by chunk, and added to their level's mosaic in frame order on one thread, so
//! a parallel build gives the same bytes as a serial one. The next chunk is prepared
//! while the current one is being added.

use super::{LevelMosaic, TileStore};
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::grid::PixelRect;
use crate::imageio::GrayImage;
use crate::params::MosaicParams;
use crate::preprocess::{PreparedFrame, ProjectionTable, prepare_frame_on_back};
use crate::survey::{Mask, MaskKind};
use crate::survey::{Role, SkippedFrame, Survey};
use rayon::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Where a build places the frames: `world_from_vehicle` for each frame of the survey
/// (`None` where the pose solve gave none), and the frames the solve left out, which
/// it reports itself (a build lists only the other frames without a pose).
#[derive(Clone, Copy, Debug)]
pub struct FramePoses<'a> {
    pub world_from_vehicle: &'a [Option<Pose2>],
    pub solve_skipped: &'a [SkippedFrame],
    /// The back's relief per level of the survey's `levels()` (spec §4.3.1), which the
    /// frames are projected onto; empty or `None`: the nominal plane.
    pub relief: &'a [Option<crate::relief::Relief>],
}

/// What to build and how.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub params: MosaicParams,
    /// Frames prepared in parallel per chunk. Default 32.
    pub chunk: usize,
    /// Use all cores (the result is the same either way).
    pub parallel: bool,
    /// Spill tiles to disk beyond `params.max_resident_tiles` per level.
    pub spill: bool,
    /// `no_map` masks (`masks.geojson`): no frame writes the mosaic inside them.
    pub no_map: Vec<Mask>,
    /// The back's relief per level (index into the build's levels); `None` or missing:
    /// the nominal plane.
    pub relief: Vec<Option<Arc<crate::relief::Relief>>>,
}

impl BuildOptions {
    pub fn new(params: MosaicParams) -> Self {
        Self {
            params,
            chunk: 32,
            parallel: true,
            spill: true,
            no_map: Vec::new(),
            relief: Vec::new(),
        }
    }
}

/// Reported after each frame is added.
#[derive(Clone, Debug)]
pub struct BuildProgress {
    /// What is being counted: frame pairs registered, then frames added.
    pub stage: BuildStage,
    pub done: usize,
    pub total: usize,
    /// Index into [`BuiltMap::levels`] of the level the frame went to.
    pub level: usize,
    /// The mosaic pixels it touched.
    pub rect: PixelRect,
    pub frame_id: String,
}

/// The stages of a build, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BuildStage {
    /// Searching reference frames for surveyed markers (`done` and `total` count frames).
    Markers,
    /// Registering reference frames against each other (`done` and `total` count pairs).
    Registering,
    /// Registering a later run's frames to the map of the runs before it (`done` and
    /// `total` count frames).
    RunToMap,
    /// Adding frames to the mosaics.
    Mosaic,
}

impl BuildStage {
    pub fn label(self) -> &'static str {
        match self {
            BuildStage::Markers => "finding markers",
            BuildStage::Registering => "registering frames",
            BuildStage::RunToMap => "registering the run to the map",
            BuildStage::Mosaic => "building mosaic",
        }
    }
}

/// One reference frame to add.
#[derive(Clone, Debug)]
pub struct FrameJob {
    pub frame_index: usize,
    pub frame_id: String,
    pub camera: usize,
    pub level: usize,
    pub world_from_camera: Pose2,
}

/// The mosaics of every level.
pub struct BuiltMap {
    pub levels: Vec<LevelMosaic>,
    pub frames_used: usize,
    pub skipped: Vec<SkippedFrame>,
}

/// Why a build stopped.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("cancelled")]
    Cancelled,
    #[error("tile storage: {0}")]
    Tiles(std::io::Error),
    #[error("{0}")]
    TooLarge(Box<Oversize>),
}

/// A level whose extent exceeds the limit, with what spans it.
#[derive(Clone, Debug, PartialEq)]
pub struct Oversize {
    pub level: Option<String>,
    pub width: u64,
    pub height: u64,
    pub resolution_m: f64,
    pub limit: u64,
    /// The frames at the extent's four edges (west, east, north, south), with the
    /// world position of their camera.
    pub extremes: Vec<(String, [f64; 2])>,
}

impl std::fmt::Display for Oversize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pixels = self.width.saturating_mul(self.height);
        let extremes: Vec<String> = self
            .extremes
            .iter()
            .map(|(id, p)| format!("{id} at ({:.1e}, {:.1e}) m", p[0], p[1]))
            .collect();
        write!(
            f,
            "level {} would span {} x {} px at {} m/px ({:.2e} pixels, about {:.1e} bytes of layers), over the limit of {:.2e} pixels; its extent comes from frames {}: check their poses and anchors, or raise the limit (`mosaic.max_level_pixels`, or --max-level-pixels)",
            self.level.as_deref().unwrap_or("(single)"),
            self.width,
            self.height,
            self.resolution_m,
            pixels as f64,
            4.0 * pixels as f64,
            self.limit as f64,
            extremes.join(", ")
        )
    }
}

/// Each camera's projection onto the mosaic grid, kept within the lens's stretch.
fn mosaic_tables(cameras: &[Camera], params: &MosaicParams) -> Vec<ProjectionTable> {
    cameras
        .iter()
        .map(|c| {
            ProjectionTable::new(c, params.resolution_m * 4.0).within_stretch(c, params.max_stretch)
        })
        .collect()
}

/// Checks, before anything is allocated, that every level's bounding box (the union of
/// its frames' footprints) stays within `max_pixels`.
pub fn check_extent(
    cameras: &[Camera],
    tables: &[ProjectionTable],
    levels: &[Option<String>],
    jobs: &[FrameJob],
    resolution_m: f64,
    max_pixels: u64,
) -> Result<(), BuildError> {
    for (index, level) in levels.iter().enumerate() {
        let mut rect: Option<PixelRect> = None;
        // (west, east, north, south): the frame and its camera's world position.
        let mut extremes: [Option<(i64, usize)>; 4] = [None; 4];
        for (k, job) in jobs.iter().enumerate().filter(|(_, j)| j.level == index) {
            let (Some(_), Some(table)) = (cameras.get(job.camera), tables.get(job.camera)) else {
                continue;
            };
            let r = crate::preprocess::footprint_rect(table, &job.world_from_camera, resolution_m);
            rect = Some(rect.map_or(r, |u| u.union(&r)));
            let edges = [
                -r.c0,
                r.c0.saturating_add(r.width as i64),
                -r.q0,
                r.q0.saturating_add(r.height as i64),
            ];
            for (slot, edge) in extremes.iter_mut().zip(edges) {
                if slot.is_none_or(|(best, _)| edge > best) {
                    *slot = Some((edge, k));
                }
            }
        }
        let Some(rect) = rect else { continue };
        let (width, height) = (rect.width as u64, rect.height as u64);
        // A union clamped at u32::MAX is over any limit too.
        if width.saturating_mul(height) > max_pixels {
            let mut named: Vec<(String, [f64; 2])> = Vec::new();
            for (_, k) in extremes.iter().flatten() {
                let job = &jobs[*k];
                if !named.iter().any(|(id, _)| *id == job.frame_id) {
                    let p = job.world_from_camera;
                    named.push((job.frame_id.clone(), [p.x, p.y]));
                }
            }
            return Err(BuildError::TooLarge(Box::new(Oversize {
                level: level.clone(),
                width,
                height,
                resolution_m,
                limit: max_pixels,
                extremes: named,
            })));
        }
    }
    Ok(())
}

// The cause is in the message, not a source: a chain printed in full says it once.
impl From<std::io::Error> for BuildError {
    fn from(e: std::io::Error) -> Self {
        BuildError::Tiles(e)
    }
}

/// The reference frames of a survey that can be added, in time order, with their
/// levels; frames without a pose are listed as skipped.
pub fn frame_jobs(
    survey: &Survey,
    poses: FramePoses<'_>,
) -> (Vec<Option<String>>, Vec<FrameJob>, Vec<SkippedFrame>) {
    let levels = survey.levels();
    let mut skipped = Vec::new();
    let mut jobs = Vec::new();
    let mut order: Vec<usize> = (0..survey.frames.len())
        .filter(|&i| survey.frames[i].role == Role::Reference)
        .collect();
    order.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
    for i in order {
        let f = &survey.frames[i];
        if survey.is_skipped(&f.frame_id) {
            continue;
        }
        let Some(world_from_vehicle) = poses.world_from_vehicle.get(i).copied().flatten() else {
            if !poses.solve_skipped.iter().any(|s| s.frame_id == f.frame_id) {
                skipped.push(SkippedFrame {
                    frame_id: f.frame_id.clone(),
                    reason: "no reference pose".into(),
                });
            }
            continue;
        };
        let camera = &survey.manifest.cameras[f.camera];
        jobs.push(FrameJob {
            frame_index: i,
            frame_id: f.frame_id.clone(),
            camera: f.camera,
            level: levels.iter().position(|l| *l == f.level).unwrap_or(0),
            world_from_camera: world_from_vehicle * camera.vehicle_from_camera,
        });
    }
    (levels, jobs, skipped)
}

/// Builds every level's mosaic from a survey's reference frames at their poses.
pub fn build_mosaics<'a>(
    survey: &Survey,
    poses: impl Into<FramePoses<'a>>,
    options: &BuildOptions,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<BuiltMap, BuildError> {
    let poses = poses.into();
    let (levels, jobs, skipped) = frame_jobs(survey, poses);
    let load = |job: &FrameJob| survey.frame_image(&survey.frames[job.frame_index]);
    let with_masks;
    let options = if survey.masks.iter().any(|m| m.kind == MaskKind::NoMap)
        || poses.relief.iter().any(Option::is_some)
    {
        let mut o = options.clone();
        o.relief = relief_of_levels(poses.relief);
        o.no_map.extend(
            survey
                .masks
                .iter()
                .filter(|m| m.kind == MaskKind::NoMap)
                .cloned(),
        );
        with_masks = o;
        &with_masks
    } else {
        options
    };
    let mut built = build_from_jobs(
        &survey.manifest.cameras,
        levels,
        &jobs,
        &load,
        options,
        on_frame,
        cancel,
    )?;
    built.skipped.extend(skipped);
    Ok(built)
}

/// A build that advances a few frames at a time, so that a view can show the mosaic
/// growing and a timeline can show the state after frame N. Frames are added in the
/// same order as [`build_mosaics`] adds them, so the finished layers are the same.
/// Tiles stay in memory.
pub struct IncrementalBuild {
    cameras: Vec<Camera>,
    tables: Vec<ProjectionTable>,
    jobs: Vec<FrameJob>,
    images: Vec<std::path::PathBuf>,
    /// The survey's decoded frames, shared with its other stages.
    decoded: crate::survey::decoded::DecodedFrames,
    params: MosaicParams,
    /// Each level's `no_map` masks.
    no_map: Vec<Vec<Mask>>,
    relief: Vec<Option<Arc<crate::relief::Relief>>>,
    pub mosaics: Vec<LevelMosaic>,
    next: usize,
    used: usize,
    pub skipped: Vec<SkippedFrame>,
}

impl IncrementalBuild {
    /// Plans the build; refused where a level would be larger than
    /// `params.max_level_pixels` (see [`check_extent`]).
    pub fn new<'a>(
        survey: &Survey,
        poses: impl Into<FramePoses<'a>>,
        params: &MosaicParams,
    ) -> Result<Self, BuildError> {
        let poses = poses.into();
        let (levels, jobs, skipped) = frame_jobs(survey, poses);
        let relief = relief_of_levels(poses.relief);
        let images = jobs
            .iter()
            .map(|j| survey.image_path(&survey.frames[j.frame_index]))
            .collect();
        let cameras = survey.manifest.cameras.clone();
        let tables = mosaic_tables(&cameras, params);
        check_extent(
            &cameras,
            &tables,
            &levels,
            &jobs,
            params.resolution_m,
            params.max_level_pixels,
        )?;
        let no_map = levels_no_map(&levels, &survey.masks);
        let mosaics = levels
            .into_iter()
            .enumerate()
            .map(|(k, level)| {
                let mut mosaic = LevelMosaic::new(
                    level,
                    params.resolution_m,
                    params.tau,
                    TileStore::in_memory(params.tile_px, usize::MAX),
                );
                mosaic.relief = relief.get(k).cloned().flatten();
                mosaic
            })
            .collect();
        Ok(Self {
            cameras,
            tables,
            jobs,
            images,
            decoded: survey.decoded.clone(),
            params: params.clone(),
            no_map,
            relief,
            mosaics,
            next: 0,
            used: 0,
            skipped,
        })
    }

    /// Frames to add in all.
    pub fn total(&self) -> usize {
        self.jobs.len()
    }

    /// Frames added (or skipped as undecodable) so far.
    pub fn done(&self) -> usize {
        self.next
    }

    /// The frames in the order they are added.
    pub fn jobs(&self) -> &[FrameJob] {
        &self.jobs
    }

    /// Prepares the next `n` frames in parallel and adds them in order; returns the
    /// level and rectangle each added frame touched.
    pub fn step(&mut self, n: usize) -> Result<Vec<(usize, PixelRect)>, BuildError> {
        let end = (self.next + n).min(self.jobs.len());
        let p = &self.params;
        let prepared: Vec<Result<PreparedFrame, String>> = (self.next..end)
            .into_par_iter()
            .map(|j| {
                let job = &self.jobs[j];
                let image = self.decoded.get(&self.images[j])?;
                let camera = &self.cameras[job.camera];
                if (image.width, image.height)
                    != (camera.intrinsics.width, camera.intrinsics.height)
                {
                    return Err(format!(
                        "image is {}x{}, its camera is {}x{}",
                        image.width,
                        image.height,
                        camera.intrinsics.width,
                        camera.intrinsics.height
                    ));
                }
                let mut frame = prepare_frame_on_back(
                    &image,
                    &self.tables[job.camera],
                    &job.world_from_camera,
                    p.resolution_m,
                    p.l_patch,
                    p.gamma_r,
                    None,
                    back_of(&self.relief, job.level, camera),
                    None,
                );
                apply_no_map(&mut frame, &self.no_map[job.level], p.resolution_m);
                Ok(frame)
            })
            .collect();
        let mut touched = Vec::new();
        for (j, frame) in (self.next..end).zip(prepared) {
            let job = &self.jobs[j];
            match frame {
                Ok(frame) => {
                    let rect = self.mosaics[job.level].add_frame(&frame)?;
                    self.used += 1;
                    touched.push((job.level, rect));
                }
                Err(reason) => self.skipped.push(SkippedFrame {
                    frame_id: job.frame_id.clone(),
                    reason,
                }),
            }
        }
        self.next = end;
        Ok(touched)
    }

    /// The finished (or partial) mosaics.
    pub fn into_built(self) -> BuiltMap {
        BuiltMap {
            levels: self.mosaics,
            frames_used: self.used,
            skipped: self.skipped,
        }
    }
}

/// Each level's relief, shared by the threads that project frames onto it.
fn relief_of_levels(
    relief: &[Option<crate::relief::Relief>],
) -> Vec<Option<Arc<crate::relief::Relief>>> {
    relief.iter().map(|r| r.clone().map(Arc::new)).collect()
}

/// The frame's view of its level's back, where the level has a relief.
fn back_of<'a>(
    relief: &'a [Option<Arc<crate::relief::Relief>>],
    level: usize,
    camera: &Camera,
) -> Option<crate::preprocess::Back<'a>> {
    Some(crate::preprocess::Back {
        relief: relief.get(level)?.as_deref()?,
        ceiling_distance_m: camera.ceiling_distance_m,
    })
}

/// Each level's `no_map` masks (a mask without a level is on every level).
fn levels_no_map(levels: &[Option<String>], masks: &[Mask]) -> Vec<Vec<Mask>> {
    levels
        .iter()
        .map(|l| {
            crate::survey::curation::masks_on(masks, MaskKind::NoMap, l.as_deref())
                .cloned()
                .collect()
        })
        .collect()
}

/// A prepared frame's pixels inside `no_map` masks become invalid, so that no frame
/// writes the mosaic there; every other pixel is as it was (the normalisation ran
/// before, on the whole frame).
fn apply_no_map(frame: &mut PreparedFrame, masks: &[Mask], resolution_m: f64) {
    if masks.is_empty() {
        return;
    }
    let r = frame.rect;
    let valid = &mut frame.valid;
    crate::survey::curation::for_pixels_inside(
        masks.iter(),
        resolution_m,
        (r.c0, r.q0),
        (r.width as usize, r.height as usize),
        |i| {
            if let Some(v) = valid.get_mut(i) {
                *v = 0;
            }
        },
    );
}

/// The pipeline over prepared job lists, with frames supplied by `load` (the survey's
/// images, or in-memory frames for benchmarks).
pub fn build_from_jobs(
    cameras: &[Camera],
    levels: Vec<Option<String>>,
    jobs: &[FrameJob],
    load: &(dyn Fn(&FrameJob) -> Result<Arc<GrayImage>, String> + Sync),
    options: &BuildOptions,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<BuiltMap, BuildError> {
    let p = &options.params;
    let tables = mosaic_tables(cameras, p);
    check_extent(
        cameras,
        &tables,
        &levels,
        jobs,
        p.resolution_m,
        p.max_level_pixels,
    )?;
    let no_map = levels_no_map(&levels, &options.no_map);
    let mut mosaics: Vec<LevelMosaic> = levels
        .into_iter()
        .enumerate()
        .map(|(k, level)| {
            let store = if options.spill {
                TileStore::new(p.tile_px, p.max_resident_tiles)
            } else {
                TileStore::in_memory(p.tile_px, p.max_resident_tiles)
            };
            let mut mosaic = LevelMosaic::new(level, p.resolution_m, p.tau, store);
            mosaic.relief = options.relief.get(k).cloned().flatten();
            mosaic
        })
        .collect();
    // Buffers of frames already added, handed back to the preparation.
    let pool: std::sync::Mutex<Vec<PreparedFrame>> = std::sync::Mutex::new(Vec::new());
    let prepare = |job: &FrameJob| -> Result<PreparedFrame, String> {
        let image = load(job)?;
        let camera = &cameras[job.camera];
        if (image.width, image.height) != (camera.intrinsics.width, camera.intrinsics.height) {
            return Err(format!(
                "image is {}x{}, its camera is {}x{}",
                image.width, image.height, camera.intrinsics.width, camera.intrinsics.height
            ));
        }
        let reuse = pool.lock().ok().and_then(|mut v| v.pop());
        let mut frame = prepare_frame_on_back(
            &image,
            &tables[job.camera],
            &job.world_from_camera,
            p.resolution_m,
            p.l_patch,
            p.gamma_r,
            None,
            back_of(&options.relief, job.level, camera),
            reuse,
        );
        if let Some(masks) = no_map.get(job.level) {
            apply_no_map(&mut frame, masks, p.resolution_m);
        }
        Ok(frame)
    };
    let total = jobs.len();
    let chunk_len = options.chunk.max(1);
    let mut done = 0usize;
    let mut used = 0usize;
    let mut skipped = Vec::new();
    let mut apply = |batch: Vec<(usize, Result<PreparedFrame, String>)>,
                     mosaics: &mut Vec<LevelMosaic>|
     -> Result<(), BuildError> {
        // Runs of consecutive frames on one level go in together (tile-parallel).
        let mut k = 0;
        while k < batch.len() {
            let level = jobs[batch[k].0].level;
            let mut end = k;
            while end < batch.len() && jobs[batch[end].0].level == level {
                end += 1;
            }
            let frames: Vec<&PreparedFrame> = batch[k..end]
                .iter()
                .filter_map(|(_, r)| r.as_ref().ok())
                .collect();
            let mut rects = mosaics[level].add_frames(&frames)?.into_iter();
            for (j, prepared) in &batch[k..end] {
                let job = &jobs[*j];
                done += 1;
                let rect = match prepared {
                    Ok(_) => {
                        used += 1;
                        rects.next().unwrap_or(PixelRect {
                            c0: 0,
                            q0: 0,
                            width: 0,
                            height: 0,
                        })
                    }
                    Err(reason) => {
                        skipped.push(SkippedFrame {
                            frame_id: job.frame_id.clone(),
                            reason: reason.clone(),
                        });
                        PixelRect {
                            c0: 0,
                            q0: 0,
                            width: 0,
                            height: 0,
                        }
                    }
                };
                on_frame(&BuildProgress {
                    stage: BuildStage::Mosaic,
                    done,
                    total,
                    level: job.level,
                    rect,
                    frame_id: job.frame_id.clone(),
                });
            }
            k = end;
        }
        if let Ok(mut v) = pool.lock() {
            for (_, prepared) in batch {
                if let Ok(frame) = prepared
                    && v.len() < 2 * chunk_len
                {
                    v.push(frame);
                }
            }
        }
        Ok(())
    };
    let prepare_chunk = |start: usize, len: usize| -> Vec<(usize, Result<PreparedFrame, String>)> {
        let indices: Vec<usize> = (start..start + len).collect();
        if options.parallel {
            indices
                .into_par_iter()
                .map(|j| (j, prepare(&jobs[j])))
                .collect()
        } else {
            indices
                .into_iter()
                .map(|j| (j, prepare(&jobs[j])))
                .collect()
        }
    };
    let chunk = options.chunk.max(1);
    let mut pending: Vec<(usize, Result<PreparedFrame, String>)> = Vec::new();
    let mut start = 0;
    while start < total {
        if cancel.load(Ordering::Relaxed) {
            return Err(BuildError::Cancelled);
        }
        let len = chunk.min(total - start);
        let batch = std::mem::take(&mut pending);
        let (next, applied) = if options.parallel {
            rayon::join(|| prepare_chunk(start, len), || apply(batch, &mut mosaics))
        } else {
            let applied = apply(batch, &mut mosaics);
            (prepare_chunk(start, len), applied)
        };
        applied?;
        pending = next;
        start += len;
    }
    if cancel.load(Ordering::Relaxed) {
        return Err(BuildError::Cancelled);
    }
    apply(pending, &mut mosaics)?;
    Ok(BuiltMap {
        levels: mosaics,
        frames_used: used,
        skipped,
    })
}
