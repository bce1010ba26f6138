//! The jobs a user runs, end to end, shared by the command line and the studio:
//! survey → reference poses ([`solve_poses`]) → mosaics → map folder, and queries
//! refined against a map ([`refine_queries`]).

use crate::anchors::ReferencePoses;
use crate::error::FormatError;
use crate::map::MapManifest;
use crate::mosaic::{BuildError, BuildOptions, BuildProgress, BuiltMap, build_mosaics};
use crate::params::Params;
use crate::survey::{Role, SkippedFrame, Survey};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

pub mod calibrate;
pub mod plan;
mod poses;
mod queries;
pub mod track;

use poses::poses_csv;
pub use poses::{PoseError, anchor_counts, pose_graph_csv, reference_pose_error, solve_poses};
pub use queries::{
    CoarseSource, QueryResult, WindowKind, best_fit_patches, evaluate_results, refine_again,
    refine_frame, refine_queries,
};

/// Why a job failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error("no reference frame could be placed: {0}")]
    NothingToBuild(String),
    #[error("reading the mosaic: {0}")]
    Mosaic(std::io::Error),
    #[error("Wi-Fi coarse poses: {0}")]
    Wifi(crate::wifi::WifiError),
    /// Why a map's gate cannot be calibrated with this survey.
    #[error("{0}")]
    Calibration(String),
    /// A parameter the job cannot run with (the calibrated gate outside its ground).
    #[error("parameters: {0}")]
    Params(crate::params::FieldError),
}

// The cause is in the message, not a source: a chain printed in full says it once.
impl From<crate::wifi::WifiError> for JobError {
    fn from(e: crate::wifi::WifiError) -> Self {
        JobError::Wifi(e)
    }
}

/// What a build did.
pub struct BuildReport {
    pub manifest: MapManifest,
    pub poses: ReferencePoses,
    pub build_s: f64,
    /// Every frame left out, with the reason (survey load, poses, decoding).
    pub skipped: Vec<SkippedFrame>,
}

/// Solves reference poses and builds the mosaics in memory.
pub fn build_in_memory(
    survey: &Survey,
    params: &Params,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<(BuiltMap, ReferencePoses), JobError> {
    build_in_memory_with(survey, params, None, on_frame, cancel)
}

/// [`build_in_memory`], taking the registrations a `store` remembers and adding the
/// ones it registers.
pub fn build_in_memory_with(
    survey: &Survey,
    params: &Params,
    store: Option<&crate::register::RegistrationStore>,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<(BuiltMap, ReferencePoses), JobError> {
    let anchors = survey.all_anchors();
    let progress = std::sync::Mutex::new(&mut *on_frame);
    let poses = solve_poses(
        survey,
        &anchors,
        &Default::default(),
        &Default::default(),
        params,
        &|stage, done, total| stage_progress(&progress, stage, done, total),
        cancel,
        store,
    );
    if cancel.load(std::sync::atomic::Ordering::Relaxed) {
        return Err(JobError::Build(BuildError::Cancelled));
    }
    let options = BuildOptions::new(params.mosaic.clone());
    let mut built = build_mosaics(survey, &poses, &options, on_frame, cancel)?;
    let mut skipped = survey.skipped_frames(Role::Reference);
    skipped.extend(poses.skipped.iter().cloned());
    skipped.append(&mut built.skipped);
    built.skipped = skipped;
    Ok((built, poses))
}

/// Reports a stage's progress (no frame, no rectangle) through a build's frame callback.
pub(crate) fn stage_progress<F: FnMut(&BuildProgress) + ?Sized>(
    on_frame: &std::sync::Mutex<&mut F>,
    stage: crate::mosaic::BuildStage,
    done: usize,
    total: usize,
) {
    if let Ok(mut on_frame) = on_frame.lock() {
        on_frame(&BuildProgress {
            stage,
            done,
            total,
            level: 0,
            rect: crate::grid::PixelRect {
                c0: 0,
                q0: 0,
                width: 0,
                height: 0,
            },
            frame_id: String::new(),
        });
    }
}

/// Builds the map of a survey into `out` (`map.json`, layers, world files, poses, and
/// the registrations, which a rebuild into `out` takes again where their inputs are
/// unchanged).
pub fn build_map(
    survey: &Survey,
    params: &Params,
    out: &Path,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<BuildReport, JobError> {
    let start = Instant::now();
    let grid = crate::plan::grid::survey_grid(survey, params.grid.model)?;
    let (store, store_warning) = crate::register::store::beside_map(out);
    let (mut built, mut poses) =
        build_in_memory_with(survey, params, Some(&store), on_frame, cancel)?;
    poses.warnings.extend(store_warning);
    if built.frames_used == 0 {
        let why = built
            .skipped
            .first()
            .map(|s| format!("{}: {}", s.frame_id, s.reason))
            .unwrap_or_else(|| "the survey has no reference frames".into());
        return Err(JobError::NothingToBuild(why));
    }
    let build_s = start.elapsed().as_secs_f64();
    let disagreeing: Vec<&crate::anchors::EdgeResidual> =
        poses.edges.iter().filter(|e| e.disagrees()).collect();
    let info = serde_json::json!({
        "alignment": poses.alignment,
        "anchors_used": poses.anchors_used,
        "anchors": anchor_counts(survey, &poses),
        "markers": poses.markers,
        "build_s": build_s,
        "reference_poses": "reference_poses.csv",
        "pose_graph": "pose_graph.csv",
        "pose_warnings": poses.warnings.iter().map(|w| w.to_string()).collect::<Vec<_>>(),
        "registration": poses.registration,
        "relief": poses.relief_summary,
        "edges": poses.edges.len(),
        "edges_disagreeing": disagreeing,
        "reference_pose_error_m": reference_pose_error(survey, &poses),
    });
    let poses_csv = poses_csv(survey, &poses);
    let graph_csv = pose_graph_csv(&poses);
    let registrations = poses.registration.is_some().then(|| store.encode_used());
    let manifest = crate::map::write_map_of_runs(
        out,
        &mut built,
        &survey.root.display().to_string(),
        params,
        info,
        Some(crate::provenance::of(survey, &survey.all_anchors())),
        &[
            ("reference_poses.csv", poses_csv.as_bytes()),
            ("pose_graph.csv", graph_csv.as_bytes()),
        ]
        .into_iter()
        .chain(
            registrations
                .as_deref()
                .map(|b| (crate::register::store::FILE_NAME, b)),
        )
        .collect::<Vec<_>>(),
        &[],
        &[],
        grid.as_ref(),
    )?;
    Ok(BuildReport {
        manifest,
        poses,
        build_s,
        skipped: built.skipped,
    })
}
