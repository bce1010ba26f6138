//! A map calibrates its own gate: reference frames are held out of the mosaic in turn,
//! refined as queries from perturbed poses whose truth is known (their reference
//! poses), and the confidence model is fitted to what they show, or the shipped model
//! checked against it ([`crate::gate`]).

use super::JobError;
use crate::evaluate::{CLOSE_M, CoarseNoise, SUCCESS_M};
use crate::gate::{ConfidenceModel, GateCalibration, GateSource, INPUTS};
use crate::geometry::{Pose2, wrap_angle};
use crate::mosaic::{BuildError, BuildOptions, FramePoses, build_mosaics};
use crate::params::Params;
use crate::rng::Rng;
use crate::survey::{Role, Survey};
use std::sync::atomic::{AtomicBool, Ordering};

/// How a map's gate is calibrated.
#[derive(Clone, Debug)]
pub struct CalibrateOptions {
    /// At most this many reference frames are held out (in blocks of
    /// [`HELD_OUT_BLOCK`], the middle one refined). Default 80.
    pub max_frames: usize,
    /// Each held-out frame is refined from this many perturbed poses: a third drawn
    /// from `noise` and searched over its sigma window, a third spread over the fixed
    /// window, a third beyond it (see [`perturbed`]). Default 6.
    pub perturbations: usize,
    /// The coarse poses' noise the sigma half is drawn from (and its window).
    pub noise: CoarseNoise,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            max_frames: 80,
            perturbations: 6,
            noise: CoarseNoise::default(),
        }
    }
}

/// Frames held out together, so that the mosaic under the refined (middle) one is made
/// of frames taken further away, as a query's is.
pub const HELD_OUT_BLOCK: usize = 3;

/// Blocks are at least this many frames apart, so that the frames around each stay in
/// its mosaic.
const MIN_STRIDE: usize = 2 * HELD_OUT_BLOCK + 2;

/// The map's own model stands only with at least this many failed and as many
/// successful pseudo-queries; below, the shipped model is checked.
pub const MIN_EACH: usize = 10;

/// The prior's weight on the shipped model, in the log-likelihood's units.
const PRIOR_WEIGHT: f64 = 2.0;

/// The weight of a pseudo-query searched beyond its window (every fit wrong) in the fit
/// and in the choice between models: a third of the pseudo-queries are such, far more
/// than among a mine's queries, and at full weight they would teach the model that
/// wrong fits are common (a model too cautious with right ones); at a quarter they are
/// about a tenth of the weight, and still show what a wrong fit looks like here.
pub const BEYOND_WEIGHT: f64 = 0.25;

/// One pseudo-query: its fold, the model's inputs, whether its best fit had evidence,
/// and its errors.
struct PseudoQuery {
    fold: usize,
    /// Its weight in the fit and the model's choice: [`BEYOND_WEIGHT`] for one
    /// searched beyond its window, else 1.
    weight: f64,
    inputs: [f64; INPUTS],
    evidence: bool,
    error_m: f64,
}

/// Calibrates the gate of a map of `survey` whose reference poses are
/// `world_from_vehicle` (one per survey frame), with the refinement parameters of
/// `params`. Two mosaics are built, each without one fold of the held-out frames, on
/// the back's `relief` where the map has it (one per level of `survey.levels()`, as
/// [`FramePoses`] takes it; empty for the plane), and the pseudo-queries are placed
/// again on it as queries are.
pub fn calibrate_gate(
    survey: &Survey,
    world_from_vehicle: &[Option<Pose2>],
    relief: &[Option<crate::relief::Relief>],
    params: &Params,
    options: &CalibrateOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<GateCalibration, JobError> {
    let held = held_out_frames(survey, world_from_vehicle, options.max_frames);
    if held.iter().all(|f| f.is_empty()) {
        return Err(JobError::Calibration(format!(
            "too few reference frames with poses to hold any out (at least {} of one camera on one level)",
            MIN_STRIDE + HELD_OUT_BLOCK
        )));
    }
    let total: usize = held.iter().map(|f| f.len()).sum::<usize>() * options.perturbations;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut queries = Vec::new();
    for (fold, blocks) in held.iter().enumerate() {
        let mut poses = world_from_vehicle.to_vec();
        for block in blocks {
            for &i in block {
                if let Some(p) = poses.get_mut(i) {
                    *p = None;
                }
            }
        }
        let mut built = build_mosaics(
            survey,
            FramePoses {
                world_from_vehicle: &poses,
                solve_skipped: &[],
                relief,
            },
            &BuildOptions::new(params.mosaic.clone()),
            &mut |_| {},
            cancel,
        )?;
        let built_map =
            crate::refine::RefineMap::from_built(&mut built, params.mosaic.resolution_m)
                .map_err(JobError::Mosaic)?;
        // The survey's `no_match` masks count in no score, as for its queries.
        let masked = built_map.with_no_match(&survey.masks);
        let map = masked.unwrap_or(built_map);
        use rayon::prelude::*;
        let fold_queries: Vec<Vec<PseudoQuery>> = blocks
            .par_iter()
            .filter_map(|block| {
                let i = block[block.len() / 2];
                let frame = survey.frames.get(i)?;
                let truth = world_from_vehicle.get(i).copied().flatten()?;
                if cancel.load(Ordering::Relaxed) {
                    return None;
                }
                let image = survey.frame_image(frame).ok()?;
                let level = map.level(&frame.level)?;
                let mut out = Vec::new();
                for k in 0..options.perturbations {
                    let (coarse, window) = perturbed(truth, i, k, params, &options.noise);
                    let r = crate::refine::refine(
                        level,
                        map.resolution_m,
                        &image,
                        survey.camera(frame),
                        coarse,
                        &window,
                        &params.mosaic,
                        crate::refine::SearchOptions::default(),
                    );
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    progress(n, total);
                    if r.score.is_finite() {
                        out.push(PseudoQuery {
                            fold,
                            weight: if k % 3 == 2 { BEYOND_WEIGHT } else { 1.0 },
                            inputs: r.features.inputs(),
                            evidence: r.features.has_evidence(),
                            error_m: r.refined.distance(&truth),
                        });
                    }
                }
                Some(out)
            })
            .collect();
        queries.extend(fold_queries.into_iter().flatten());
        if cancel.load(Ordering::Relaxed) {
            return Err(JobError::Build(BuildError::Cancelled));
        }
    }
    let held_out = held.iter().map(|f| f.len()).sum();
    Ok(fit_gate(&queries, held_out, params))
}

/// Calibrates the gate of the map in `map_dir`, built from `survey`, for `params`'
/// refinement (the mosaic parameters are the map's), and records it in its `map.json`.
pub fn calibrate_map(
    map_dir: &std::path::Path,
    survey: &Survey,
    params: &Params,
    options: &CalibrateOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<GateCalibration, JobError> {
    let mut map = crate::map::Map::load(map_dir)?;
    // The survey must be the one the map was built from: its frames at the map's poses.
    if let Some(recorded) = &map.manifest.provenance {
        let frames =
            |s: &crate::provenance::SurveySource| s.files.get("frames.csv").cloned().flatten();
        let here = crate::provenance::of(survey, &[])
            .surveys
            .first()
            .and_then(frames);
        if here.is_some() && !recorded.surveys.iter().any(|s| frames(s) == here) {
            return Err(JobError::Calibration(format!(
                "{}/frames.csv is not the one the map was built from (map.json's provenance records another): calibrate with that survey, or build the map from this one first",
                survey.root.display()
            )));
        }
    }
    let mut params = params.clone();
    params.mosaic = map.manifest.params.mosaic.clone();
    let by_id: std::collections::HashMap<String, Pose2> = map
        .reference_poses()?
        .into_iter()
        .map(|p| (p.frame_id, p.world_from_vehicle))
        .collect();
    let poses: Vec<Option<Pose2>> = survey
        .frames
        .iter()
        .map(|f| {
            (f.role == Role::Reference)
                .then(|| by_id.get(&f.frame_id).copied())
                .flatten()
        })
        .collect();
    if poses.iter().all(Option::is_none) {
        return Err(JobError::Calibration(format!(
            "none of {}'s reference frames is in the map's reference_poses.csv: calibrate with the survey the map was built from",
            survey.root.display()
        )));
    }
    // The back the map was built on, per level of the survey.
    let relief = map.relief_by_level(&survey.levels())?;
    let gate = calibrate_gate(survey, &poses, &relief, &params, options, progress, cancel)?;
    map.set_gate(Some(gate.clone()))?;
    Ok(gate)
}

/// The held-out blocks of each of two folds: per camera and level, the reference frames
/// with a pose in time order, a block of [`HELD_OUT_BLOCK`] every `stride` frames
/// (blocks alternate between the folds), `stride` at least four blocks so that the
/// frames around each block stay in its mosaic.
fn held_out_frames(
    survey: &Survey,
    world_from_vehicle: &[Option<Pose2>],
    max_frames: usize,
) -> [Vec<Vec<usize>>; 2] {
    let mut runs: std::collections::BTreeMap<(usize, Option<String>), Vec<usize>> =
        Default::default();
    let mut usable = 0;
    for (i, f) in survey.frames.iter().enumerate() {
        if f.role == Role::Reference
            && !survey.is_skipped(&f.frame_id)
            && world_from_vehicle.get(i).copied().flatten().is_some()
        {
            runs.entry((f.camera, f.level.clone())).or_default().push(i);
            usable += 1;
        }
    }
    let stride = (usable / max_frames.max(1)).max(MIN_STRIDE);
    let mut folds: [Vec<Vec<usize>>; 2] = [Vec::new(), Vec::new()];
    let mut next = 0;
    for frames in runs.values_mut() {
        frames.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
        // Not the ends: a block there would have mosaic on one side only.
        let mut start = stride / 2;
        while start + HELD_OUT_BLOCK + stride / 2 <= frames.len() {
            folds[next % 2].push(frames[start..start + HELD_OUT_BLOCK].to_vec());
            next += 1;
            start += stride;
        }
    }
    folds
}

/// The `k`-th perturbed coarse pose of frame `i` and the window it is searched over,
/// by `k % 3`: drawn from `noise` and searched over its sigma window; uniform over
/// 90 % of the fixed window; or 1.3 to 3 fixed half-widths along, either way, where the
/// truth lies outside the fixed window and every fit is wrong: what a wrong fit looks
/// like on this ceiling.
fn perturbed(
    truth: Pose2,
    i: usize,
    k: usize,
    params: &Params,
    noise: &CoarseNoise,
) -> (Pose2, crate::params::RefineParams) {
    let mut rng = Rng::derive(noise.seed ^ 0x9a7e, (i as u64) << 8 | k as u64);
    let r = &params.refine;
    let inside = |rng: &mut Rng, half: f64| rng.range(-0.9 * half, 0.9 * half);
    let (axial, traverse, turn, window) = match k % 3 {
        0 => (
            rng.gauss(noise.axial_m),
            rng.gauss(noise.traverse_m),
            rng.gauss(noise.heading_rad),
            crate::refine::sigma_window(r, &noise.sigma()),
        ),
        1 => (
            inside(&mut rng, r.axial_m),
            inside(&mut rng, r.traverse_m),
            inside(&mut rng, r.rot_rad),
            r.clone(),
        ),
        _ => {
            let side = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            (
                side * rng.range(1.3 * r.axial_m, 3.0 * r.axial_m),
                inside(&mut rng, r.traverse_m),
                inside(&mut rng, r.rot_rad),
                r.clone(),
            )
        }
    };
    let [dx, dy] = truth.rotate([axial, traverse]);
    (
        Pose2::new(truth.x + dx, truth.y + dy, wrap_angle(truth.theta + turn)),
        window,
    )
}

/// The calibration from the pseudo-queries: the map's own model where enough of them
/// failed and succeeded and its cross-validated predictions beat the shipped model's,
/// else the shipped model, with the chosen one's reliability.
fn fit_gate(queries: &[PseudoQuery], held_out_frames: usize, params: &Params) -> GateCalibration {
    let shipped = ConfidenceModel::SHIPPED;
    let success: Vec<bool> = queries.iter().map(|q| q.error_m < SUCCESS_M).collect();
    let predict = |model: &ConfidenceModel, q: &PseudoQuery| {
        if q.evidence {
            model.probability(&q.inputs)
        } else {
            0.0
        }
    };
    let samples = |fold: Option<usize>| -> Vec<([f64; INPUTS], bool, f64)> {
        queries
            .iter()
            .zip(&success)
            .filter(|(q, _)| q.evidence && fold.is_none_or(|f| q.fold != f))
            .map(|(q, &ok)| (q.inputs, ok, q.weight))
            .collect()
    };
    let weights: Vec<f64> = queries.iter().map(|q| q.weight).collect();
    let brier = |p: &[f64]| crate::gate::weighted_brier(p, &success, &weights);
    let shipped_p: Vec<f64> = queries.iter().map(|q| predict(&shipped, q)).collect();
    let shipped_brier = brier(&shipped_p);
    let all = samples(None);
    let failed = all.iter().filter(|s| !s.1).count();
    let succeeded = all.len() - failed;
    // Each fold predicted by the model fitted on the other.
    let cross: Option<Vec<f64>> = (failed >= MIN_EACH && succeeded >= MIN_EACH)
        .then(|| {
            let models: Vec<ConfidenceModel> = (0..2)
                .map(|f| ConfidenceModel::fit(&samples(Some(f)), &shipped, PRIOR_WEIGHT))
                .collect::<Option<_>>()?;
            Some(
                queries
                    .iter()
                    .map(|q| predict(&models[q.fold.min(1)], q))
                    .collect(),
            )
        })
        .flatten();
    let fitted = cross
        .filter(|p| brier(p) < shipped_brier)
        .and_then(|p| Some((ConfidenceModel::fit(&all, &shipped, PRIOR_WEIGHT)?, p)));
    let threshold = params.refine.threshold;
    let count = |p: &[f64]| {
        let applied: Vec<bool> = p.iter().map(|&p| p >= threshold).collect();
        let wrong = applied
            .iter()
            .zip(&success)
            .filter(|(a, s)| **a && !**s)
            .count();
        (applied, wrong)
    };
    let (shipped_applied, shipped_applied_wrong) = count(&shipped_p);
    let (source, model, predicted) = match fitted {
        Some((model, p)) => (GateSource::Fitted, model, p),
        None => (GateSource::Shipped, shipped, shipped_p),
    };
    let (applied, applied_wrong) = count(&predicted);
    let close: Vec<bool> = queries.iter().map(|q| q.error_m < CLOSE_M).collect();
    let close_n = close.iter().filter(|&&c| c).count();
    GateCalibration {
        source,
        model,
        score: params.refine.score,
        resolution_m: params.mosaic.resolution_m,
        query_size_m: [params.refine.query_width_m, params.refine.query_height_m],
        threshold,
        held_out_frames,
        pseudo_queries: queries.len(),
        successes: success.iter().filter(|&&s| s).count(),
        applied: applied.iter().filter(|&&a| a).count(),
        applied_wrong,
        shipped_applied: shipped_applied.iter().filter(|&&a| a).count(),
        shipped_applied_wrong,
        close_fits_applied: (close_n > 0).then(|| {
            close
                .iter()
                .zip(&applied)
                .filter(|(c, a)| **c && **a)
                .count() as f64
                / close_n as f64
        }),
        reliability: crate::evaluate::reliability(&predicted, &success, 10),
        brier: brier(&predicted),
        shipped_brier,
        auc: crate::evaluate::roc_auc(&predicted, &success),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn query(fold: usize, margin: f64, ok: bool) -> PseudoQuery {
        PseudoQuery {
            fold,
            weight: 1.0,
            inputs: [margin, 1.0, 1.0, margin, 0.9, 1.0, 8.0],
            evidence: true,
            error_m: if ok { 0.003 } else { 0.5 },
        }
    }

    #[test]
    fn a_map_that_fails_where_the_shipped_model_is_sure_gets_its_own_model() {
        // Fits with a margin of 0.1 are right only one time in four here, where the
        // shipped model calls them near-certain: the map's own model must say so.
        let mut queries = Vec::new();
        for k in 0..200 {
            let fold = k % 2;
            queries.push(query(fold, 0.3, true));
            queries.push(query(fold, 0.1, k % 4 == 0));
        }
        let p = Params::default();
        let g = fit_gate(&queries, 100, &p);
        assert_eq!(g.source, GateSource::Fitted);
        assert!(g.brier < g.shipped_brier);
        let weak = g.model.probability(&query(0, 0.1, true).inputs);
        let strong = g.model.probability(&query(0, 0.3, true).inputs);
        assert!(weak < 0.5 && strong > 0.9, "weak {weak}, strong {strong}");
        assert!(ConfidenceModel::SHIPPED.probability(&query(0, 0.1, true).inputs) > 0.9);
        assert_eq!(g.pseudo_queries, 400);
        assert_eq!(g.successes, 250);
    }

    #[test]
    fn a_map_whose_fits_all_succeed_keeps_the_shipped_model_checked() {
        let queries: Vec<PseudoQuery> = (0..100).map(|k| query(k % 2, 0.3, true)).collect();
        let g = fit_gate(&queries, 50, &Params::default());
        assert_eq!(g.source, GateSource::Shipped);
        assert_eq!(g.model, ConfidenceModel::SHIPPED);
        assert_eq!(g.applied_wrong, 0);
        assert_eq!(g.close_fits_applied, Some(1.0));
        assert!(g.auc.is_none(), "every fit succeeded");
    }
}
