//! Queries refined against a map: every query of a survey in parallel, one frame, a
//! reviewer's second look, and the evaluation of the results.

use super::JobError;
use crate::geometry::Pose2;
use crate::mosaic::BuildError;
use crate::params::Params;
use crate::survey::{Role, SkippedFrame, Survey};
use crate::wifi::{WifiCoarse, WifiCoarseMiss};
use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// One query's refinement, as `timtam refine` reports it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QueryResult {
    pub frame_id: String,
    pub level: Option<String>,
    #[serde(with = "crate::geometry::pose_array")]
    pub coarse: Pose2,
    /// Where the coarse pose came from: `survey` or `simulated` (from ground truth).
    pub coarse_source: String,
    /// The best fit, applied or not.
    #[serde(with = "crate::geometry::pose_array")]
    pub refined: Pose2,
    /// The refined pose where applied, else the coarse one.
    #[serde(rename = "final", with = "crate::geometry::pose_array")]
    pub final_pose: Pose2,
    pub applied: bool,
    /// Best score; null when no candidate overlapped the mosaic enough.
    pub score: Option<f64>,
    pub confidence: f64,
    #[serde(with = "crate::geometry::pose_array::option")]
    pub gt: Option<Pose2>,
    /// The search half-widths used: axial (m), traverse (m), heading (rad).
    pub window: [f64; 3],
    /// What the confidence was read from.
    #[serde(default)]
    pub fit: crate::refine::FitFeatures,
    /// Whether the search took a second, wider look (see [`crate::refine::refine`]).
    #[serde(default)]
    pub second_look: bool,
    pub time_ms: f64,
    /// Why the refinement was not applied.
    pub reason: Option<String>,
    /// Where the search started from when not from `coarse`: the pose the placed
    /// queries beside it in time predict, for a query without odometry that its
    /// coarse window missed ([`super::track`]).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        with = "crate::geometry::pose_array::option"
    )]
    pub tracked: Option<Pose2>,
}

impl QueryResult {
    /// Position error of `pose` from the ground truth, metres (None without one).
    pub fn error_of(&self, pose: Pose2) -> Option<f64> {
        self.gt.map(|g| pose.distance(&g))
    }

    /// Position error of the final pose (what the vehicle is told), metres.
    pub fn error_m(&self) -> Option<f64> {
        self.error_of(self.final_pose)
    }

    /// Position error of the coarse pose, metres.
    pub fn coarse_error_m(&self) -> Option<f64> {
        self.error_of(self.coarse)
    }

    /// Position error of the best fit, applied or not, metres.
    pub fn refined_error_m(&self) -> Option<f64> {
        self.error_of(self.refined)
    }

    /// The search window this result used, as refinement parameters: `params` with
    /// its half-widths.
    pub fn window_params(
        &self,
        params: &crate::params::RefineParams,
    ) -> crate::params::RefineParams {
        let mut p = params.clone();
        p.axial_m = self.window[0];
        p.traverse_m = self.window[1];
        p.rot_rad = self.window[2];
        p
    }
}

/// Which window a coarse pose with known sigmas is searched over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowKind {
    /// `refine.window_sigmas` of the sigmas on each axis (spec §4.4, v2).
    #[default]
    Sigma,
    /// The fixed `refine.axial_m`, `traverse_m` and `rot_rad`, whatever the sigmas.
    Fixed,
}

/// Where query frames' coarse poses come from.
pub enum CoarseSource<'a> {
    /// The survey's `coarse_*` columns; where a query has none, one simulated from its
    /// ground truth with this noise. The window follows the sigmas (the survey's, or the
    /// noise's for a simulated pose) unless told otherwise.
    Survey(&'a crate::evaluate::CoarseNoise, WindowKind),
    /// Wi-Fi (see [`crate::wifi::query_coarse_poses`]), each with its own search window.
    Wifi(&'a HashMap<String, Result<WifiCoarse, WifiCoarseMiss>>),
}

/// Refines every query frame of a survey against a map, in parallel. Queries without
/// a coarse pose from `source`, or whose level has no mosaic, are skipped with the
/// reason.
pub fn refine_queries(
    survey: &Survey,
    map: &crate::refine::RefineMap,
    params: &Params,
    source: &CoarseSource,
    on_query: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<(Vec<QueryResult>, Vec<SkippedFrame>), JobError> {
    use rayon::prelude::*;
    crate::gate::check(params, map.gate.as_ref()).map_err(JobError::Params)?;
    // The survey's `no_match` masks: those pixels do not count in any score.
    let masked = map.with_no_match(&survey.masks);
    let map = masked.as_ref().unwrap_or(map);
    let mut skipped = survey.skipped_frames(Role::Query);
    let mut work = Vec::new();
    for (k, (_, f)) in survey.usable_frames(Role::Query).enumerate() {
        let mut refine_params = params.refine.clone();
        let mut either_direction = false;
        let coarse = match source {
            CoarseSource::Survey(noise, window) => match (f.coarse, f.gt) {
                (Some(c), _) => {
                    if let (Some(sigma), WindowKind::Sigma) = (&f.coarse_sigma, window) {
                        refine_params = crate::refine::sigma_window(&refine_params, sigma);
                    }
                    (c, "survey")
                }
                (None, Some(gt)) => {
                    if *window == WindowKind::Sigma {
                        refine_params = crate::refine::sigma_window(&refine_params, &noise.sigma());
                    }
                    (crate::evaluate::simulated_coarse(gt, noise, k), "simulated")
                }
                (None, None) => {
                    skipped.push(SkippedFrame {
                        frame_id: f.frame_id.clone(),
                        reason: "no coarse estimate and no ground truth to simulate one".into(),
                    });
                    continue;
                }
            },
            CoarseSource::Wifi(poses) => match poses.get(&f.frame_id) {
                Some(Ok(w)) => {
                    refine_params.axial_m = refine_params.axial_m.max(w.axial_m);
                    refine_params.traverse_m = refine_params.traverse_m.max(w.traverse_m);
                    refine_params.rot_rad = refine_params.rot_rad.max(w.rot_rad);
                    either_direction = w.either_direction;
                    (w.pose, "wifi")
                }
                Some(Err(miss)) => {
                    skipped.push(SkippedFrame {
                        frame_id: f.frame_id.clone(),
                        reason: miss.to_string(),
                    });
                    continue;
                }
                None => {
                    skipped.push(SkippedFrame {
                        frame_id: f.frame_id.clone(),
                        reason: "no Wi-Fi coarse pose".into(),
                    });
                    continue;
                }
            },
        };
        if !coarse.0.is_finite() {
            skipped.push(SkippedFrame {
                frame_id: f.frame_id.clone(),
                reason: format!(
                    "the coarse pose ({}) is not finite: {:?}",
                    coarse.1, coarse.0
                ),
            });
            continue;
        }
        if map.level(&f.level).is_none() {
            let level = f.level.clone().unwrap_or_else(|| "(single)".into());
            skipped.push(SkippedFrame {
                frame_id: f.frame_id.clone(),
                reason: format!("the map has no mosaic of level {level}"),
            });
            continue;
        }
        work.push((f, coarse, refine_params, either_direction));
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let total = work.len();
    let outcomes: Vec<Result<QueryResult, SkippedFrame>> =
        work.par_iter()
            .map(|(f, (coarse, source), refine_params, either_direction)| {
                if cancel.load(std::sync::atomic::Ordering::Relaxed) {
                    return Err(SkippedFrame {
                        frame_id: f.frame_id.clone(),
                        reason: "cancelled".into(),
                    });
                }
                let start = Instant::now();
                let skip = |reason| SkippedFrame {
                    frame_id: f.frame_id.clone(),
                    reason,
                };
                let image = crate::imageio::load_gray(&survey.image_path(f)).map_err(skip)?;
                let refine_from = |coarse: Pose2| {
                    refine_decoded(survey, map, f, &image, coarse, refine_params, &params.mosaic)
                        .map_err(skip)
                };
                let mut r = refine_from(*coarse)?;
                let mut coarse = *coarse;
                if *either_direction {
                    // A gallery's direction: the vehicle may face either way along it.
                    let reversed =
                        Pose2::new(coarse.x, coarse.y, crate::geometry::wrap_angle(coarse.theta + std::f64::consts::PI));
                    let mut other = refine_from(reversed)?;
                    if other.score < r.score || !r.score.is_finite() {
                        std::mem::swap(&mut r, &mut other);
                        coarse = reversed;
                    }
                    // Both ways confident, at different places: the ceiling repeats
                    // within the window, and neither can be trusted.
                    let apart = r.refined.distance(&other.refined);
                    if r.applied && other.applied && apart > refine_params.exclusion_m {
                        r.applied = false;
                        r.final_pose = r.coarse;
                        r.reason = Some(format!(
                            "both directions along the gallery fit confidently, {apart:.2} m apart: the ceiling repeats within the window"
                        ));
                    }
                }
                on_query(
                    done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                    total,
                );
                Ok(QueryResult {
                    frame_id: f.frame_id.clone(),
                    level: f.level.clone(),
                    coarse,
                    coarse_source: source.to_string(),
                    refined: r.refined,
                    final_pose: r.final_pose,
                    applied: r.applied,
                    score: r.score.is_finite().then_some(r.score),
                    confidence: r.confidence,
                    gt: f.gt,
                    window: [
                        refine_params.axial_m,
                        refine_params.traverse_m,
                        refine_params.rot_rad,
                    ],
                    time_ms: start.elapsed().as_secs_f64() * 1e3,
                    fit: r.features,
                    second_look: r.second_look,
                    reason: r.reason,
                    tracked: None,
                })
            })
            .collect();
    if cancel.load(std::sync::atomic::Ordering::Relaxed) {
        return Err(JobError::Build(BuildError::Cancelled));
    }
    let mut results = Vec::new();
    for o in outcomes {
        match o {
            Ok(r) => results.push(r),
            Err(s) => skipped.push(s),
        }
    }
    // Queries placed by the scans alone (no odometry) that the window missed: again
    // from the placed queries beside them in time.
    let untracked: Vec<&crate::survey::Frame> = work
        .iter()
        .filter(|(_, _, _, either_direction)| *either_direction)
        .map(|(f, ..)| *f)
        .collect();
    if !untracked.is_empty() {
        super::track::follow_the_track(survey, map, params, &untracked, &mut results, cancel);
    }
    if cancel.load(std::sync::atomic::Ordering::Relaxed) {
        return Err(JobError::Build(BuildError::Cancelled));
    }
    Ok((results, skipped))
}

/// Decodes one query frame and refines `coarse` against its level's mosaic (the score
/// surface included, for a reviewer's inspector).
pub fn refine_frame(
    survey: &Survey,
    map: &crate::refine::RefineMap,
    frame: &crate::survey::Frame,
    coarse: Pose2,
    refine_params: &crate::params::RefineParams,
    mosaic_params: &crate::params::MosaicParams,
) -> Result<crate::refine::Refinement, String> {
    let image = crate::imageio::load_gray(&survey.image_path(frame))?;
    refine_decoded(
        survey,
        map,
        frame,
        &image,
        coarse,
        refine_params,
        mosaic_params,
    )
}

/// [`refine_frame`] with the frame's image already decoded.
fn refine_decoded(
    survey: &Survey,
    map: &crate::refine::RefineMap,
    frame: &crate::survey::Frame,
    image: &crate::imageio::GrayImage,
    coarse: Pose2,
    refine_params: &crate::params::RefineParams,
    mosaic_params: &crate::params::MosaicParams,
) -> Result<crate::refine::Refinement, String> {
    let level = map
        .level(&frame.level)
        .ok_or_else(|| "the map has no mosaic of the frame's level".to_string())?;
    Ok(crate::refine::refine(
        level,
        map.resolution_m,
        image,
        survey.camera(frame),
        coarse,
        refine_params,
        mosaic_params,
        crate::refine::SearchOptions::default(),
    ))
}

/// Refines a result's query again from its coarse pose over the window it was searched
/// with: the score surface a reviewer inspects, or a recording shows.
pub fn refine_again(
    survey: &Survey,
    map: &crate::refine::RefineMap,
    params: &Params,
    result: &QueryResult,
) -> Result<crate::refine::Refinement, String> {
    let frame = survey
        .frames
        .iter()
        .find(|f| f.frame_id == result.frame_id)
        .ok_or_else(|| format!("frame {} is not in the survey", result.frame_id))?;
    refine_frame(
        survey,
        map,
        frame,
        result.tracked.unwrap_or(result.coarse),
        &result.window_params(&params.refine),
        &params.mosaic,
    )
}

/// The evaluation of refinement results that have ground truth.
pub fn evaluate_results(results: &[QueryResult]) -> crate::evaluate::Summary {
    let evaluated: Vec<crate::evaluate::Evaluated> = results
        .iter()
        .filter_map(|r| {
            Some(crate::evaluate::Evaluated {
                coarse: r.coarse,
                refined: r.refined,
                final_pose: r.final_pose,
                gt: r.gt?,
                applied: r.applied,
                confidence: r.confidence,
            })
        })
        .collect();
    crate::evaluate::summarise(&evaluated)
}

/// The query (warped at its best fit, normalised) beside the mosaic under it, for a
/// reviewer's picture of a refinement.
pub fn best_fit_patches(
    survey: &Survey,
    map: &crate::refine::RefineMap,
    params: &Params,
    result: &QueryResult,
) -> Option<crate::plots::WorstCase> {
    let frame = survey
        .frames
        .iter()
        .find(|f| f.frame_id == result.frame_id)?;
    let level = map.level(&frame.level)?;
    let image = crate::imageio::load_gray(&survey.image_path(frame)).ok()?;
    let camera = survey.camera(frame);
    let r = map.resolution_m;
    let table = crate::preprocess::ProjectionTable::new(camera, r * 4.0)
        .cropped(params.refine.query_width_m, params.refine.query_height_m);
    let pose = result.refined;
    let q = crate::preprocess::prepare_frame(
        &image,
        &table,
        &(pose * camera.vehicle_from_camera),
        r,
        params.mosaic.l_patch,
        params.refine.gamma_q,
        None,
    );
    let (w, h) = (q.rect.width as usize, q.rect.height as usize);
    let mut mosaic = vec![0u8; w * h];
    let lw = level.layers.width as i64;
    for row in 0..h {
        for col in 0..w {
            let (x, y) = (
                q.rect.c0 + col as i64 - level.c0,
                q.rect.q0 + row as i64 - level.q0,
            );
            if x >= 0 && y >= 0 && x < lw && y < level.layers.height as i64 {
                let j = (y * lw + x) as usize;
                if level.layers.v[j] != 0 {
                    mosaic[row * w + col] = level.layers.m[j];
                }
            }
        }
    }
    let query: Vec<u8> = q
        .value
        .iter()
        .zip(&q.valid)
        .map(|(&v, &ok)| if ok != 0 { v } else { 0 })
        .collect();
    let err = |p: Pose2| result.error_of(p);
    let label = format!(
        "{}  COARSE {}  BEST FIT {}  FINAL {}  CONF {:.3}{}",
        result.frame_id.to_uppercase(),
        err(result.coarse)
            .map(|e| format!("{e:.2} M"))
            .unwrap_or_default(),
        err(result.refined)
            .map(|e| format!("{:.1} MM", 1e3 * e))
            .unwrap_or_default(),
        err(result.final_pose)
            .map(|e| format!("{e:.3} M"))
            .unwrap_or_default(),
        result.confidence,
        if result.applied {
            "  APPLIED"
        } else {
            "  NOT APPLIED"
        }
    );
    Some(crate::plots::WorstCase {
        label,
        width: w as u32,
        height: h as u32,
        query,
        mosaic,
    })
}
