//! The jobs a user runs, end to end, shared by the command line and the studio:
//! survey → reference poses → mosaics → map folder.

use crate::anchors::{AdjustmentNoise, ReferencePoses, solve_reference_poses};
use crate::error::FormatError;
use crate::map::{MapManifest, write_map};
use crate::mosaic::{BuildError, BuildOptions, BuildProgress, BuiltMap, build_mosaics};
use crate::params::Params;
use crate::survey::{Role, SkippedFrame, Survey};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Why a job failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error("no reference frame could be placed: {0}")]
    NothingToBuild(String),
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
    let anchors = survey.all_anchors();
    let poses = solve_reference_poses(&survey.frames, &anchors, &AdjustmentNoise::default());
    let options = BuildOptions::new(params.mosaic.clone());
    let mut built = build_mosaics(survey, &poses, &options, on_frame, cancel)?;
    let mut skipped: Vec<SkippedFrame> = survey
        .skipped
        .iter()
        .filter(|s| {
            survey
                .frames
                .iter()
                .any(|f| f.frame_id == s.frame_id && f.role == Role::Reference)
        })
        .cloned()
        .collect();
    skipped.extend(poses.skipped.iter().cloned());
    skipped.append(&mut built.skipped);
    built.skipped = skipped;
    Ok((built, poses))
}

/// Builds the map of a survey into `out` (`map.json`, layers, world files, poses).
pub fn build_map(
    survey: &Survey,
    params: &Params,
    out: &Path,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<BuildReport, JobError> {
    let start = Instant::now();
    let (mut built, poses) = build_in_memory(survey, params, on_frame, cancel)?;
    if built.frames_used == 0 {
        let why = built
            .skipped
            .first()
            .map(|s| format!("{}: {}", s.frame_id, s.reason))
            .unwrap_or_else(|| "the survey has no reference frames".into());
        return Err(JobError::NothingToBuild(why));
    }
    let build_s = start.elapsed().as_secs_f64();
    let info = serde_json::json!({
        "alignment": poses.alignment,
        "anchors_used": poses.anchors_used,
        "build_s": build_s,
        "reference_poses": "reference_poses.csv",
    });
    crate::io::create_dir_all(out)?;
    write_poses_csv(survey, &poses, &out.join("reference_poses.csv"))?;
    let manifest = write_map(
        out,
        &mut built,
        &survey.root.display().to_string(),
        params,
        info,
    )?;
    Ok(BuildReport {
        manifest,
        poses,
        build_s,
        skipped: built.skipped,
    })
}

fn write_poses_csv(
    survey: &Survey,
    poses: &ReferencePoses,
    path: &Path,
) -> Result<(), FormatError> {
    let mut text = String::from("frame_id,x,y,theta\n");
    for (f, p) in survey.frames.iter().zip(&poses.world_from_vehicle) {
        if let Some(p) = p {
            text.push_str(&format!("{},{},{},{}\n", f.frame_id, p.x, p.y, p.theta));
        }
    }
    crate::io::write_atomic(path, text.as_bytes())
}
