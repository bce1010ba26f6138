//! The reports of a refinement run and of an evaluation (spec §5: `timtam refine` and
//! `timtam eval`'s JSON), typed: the jobs that make them, the two-stage figures, and the
//! evaluation's PNG plots. The command line serialises these; the studio shows them.

use crate::error::FormatError;
use crate::evaluate::{CoarseNoise, SUCCESS_M, Stats, Summary, fraction, or_none};
use crate::mosaic::BuildProgress;
use crate::params::{ConfidenceKind, Params, ScoreKind};
use crate::pipeline::{self, CoarseSource, JobError, QueryResult, WindowKind};
use crate::refine::RefineMap;
use crate::survey::{Role, SkippedFrame, Survey};
use crate::wifi::{WifiCoarse, WifiCoarseMiss};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// `format` of `timtam refine`'s JSON.
pub const REFINE_FORMAT: &str = "timtam-refine/1";
/// `format` of `timtam eval`'s JSON.
pub const EVAL_FORMAT: &str = "timtam-eval/1";

/// Where query frames' coarse poses come from (`coarse_mode` in the reports).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CoarseMode {
    /// The survey's coarse columns; simulated from ground truth where absent.
    #[default]
    Survey,
    /// Wi-Fi localisation on the pose graph, aligned with the query run's odometry.
    Wifi,
}

/// The coarse stage of a run: where coarse poses come from, and the noise of the ones
/// simulated from ground truth where the survey has none ([`CoarseMode::Survey`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CoarseSpec {
    pub mode: CoarseMode,
    pub noise: CoarseNoise,
    pub window: WindowKind,
}

/// Every query's Wi-Fi coarse pose, or why it has none, by frame id.
pub type WifiCoarsePoses = HashMap<String, Result<WifiCoarse, WifiCoarseMiss>>;

/// A query's refinement time: mean and median in milliseconds, and the threads the
/// queries were refined on in parallel (each query on one of them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MeanMedian {
    pub mean: f64,
    pub median: f64,
    pub threads: usize,
}

/// The two-stage figures (spec §4.6): how many usable queries got a Wi-Fi coarse pose,
/// how many ended within [`SUCCESS_M`] of the truth, and the coarse stage's error.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TwoStageSummary {
    pub queries: usize,
    pub wifi_available: usize,
    #[serde(serialize_with = "or_none")]
    pub availability: Option<f64>,
    pub succeeded: usize,
    #[serde(serialize_with = "or_none")]
    pub success_rate: Option<f64>,
    pub success_m: f64,
    #[serde(serialize_with = "or_none")]
    pub wifi_coarse_error_m: Option<Stats>,
}

impl TwoStageSummary {
    pub fn of(survey: &Survey, wifi: &WifiCoarsePoses, results: &[QueryResult]) -> Self {
        let usable: Vec<&crate::Frame> =
            survey.usable_frames(Role::Query).map(|(_, f)| f).collect();
        let with_gt = usable.iter().filter(|f| f.gt.is_some()).count();
        let available = usable
            .iter()
            .filter(|f| matches!(wifi.get(&f.frame_id), Some(Ok(_))))
            .count();
        let succeeded = results
            .iter()
            .filter(|r| r.error_m().is_some_and(|e| e < SUCCESS_M))
            .count();
        let coarse: Vec<f64> = results
            .iter()
            .filter_map(QueryResult::coarse_error_m)
            .collect();
        TwoStageSummary {
            queries: usable.len(),
            wifi_available: available,
            availability: fraction(available, usable.len()),
            succeeded,
            success_rate: fraction(succeeded, with_gt),
            success_m: SUCCESS_M,
            wifi_coarse_error_m: Stats::of(&coarse),
        }
    }
}

/// A refinement run over a survey's queries.
pub struct RefineRun {
    pub results: Vec<QueryResult>,
    pub skipped: Vec<SkippedFrame>,
    /// The Wi-Fi coarse poses, in [`CoarseMode::Wifi`].
    pub wifi: Option<WifiCoarsePoses>,
    /// Problems that did not stop the run (the Wi-Fi scene's).
    pub warnings: Vec<String>,
}

impl RefineRun {
    /// The two-stage figures, in [`CoarseMode::Wifi`].
    pub fn two_stage(&self, survey: &Survey) -> Option<TwoStageSummary> {
        self.wifi
            .as_ref()
            .map(|w| TwoStageSummary::of(survey, w, &self.results))
    }
}

/// Every query's Wi-Fi coarse pose (scans aligned with the query run's odometry and
/// snapped to the pose graph), with the Wi-Fi scene's warnings.
pub fn wifi_coarse_poses(
    survey: &Survey,
    params: &Params,
) -> Result<(WifiCoarsePoses, Vec<String>), crate::wifi::WifiError> {
    let graph = survey
        .graph
        .as_ref()
        .ok_or(crate::wifi::WifiError::NoGraph)?;
    let scene = crate::wifi::WifiScene::new(
        graph,
        &survey.access_points,
        &survey.galleries,
        &params.wifi,
    );
    let poses =
        crate::wifi::query_coarse_poses(survey, &scene, &crate::wifi::WifiCoarseOptions::default());
    Ok((poses, scene.warnings()))
}

/// Refines every query of `survey` against `map`, the coarse poses as `coarse` says.
pub fn refine_survey(
    survey: &Survey,
    map: &RefineMap,
    params: &Params,
    coarse: &CoarseSpec,
    on_query: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<RefineRun, JobError> {
    let (wifi, warnings) = match coarse.mode {
        CoarseMode::Survey => (None, Vec::new()),
        CoarseMode::Wifi => {
            let (poses, warnings) = wifi_coarse_poses(survey, params)?;
            (Some(poses), warnings)
        }
    };
    let source = match &wifi {
        None => CoarseSource::Survey(&coarse.noise, coarse.window),
        Some(w) => CoarseSource::Wifi(w),
    };
    let (results, skipped) =
        pipeline::refine_queries(survey, map, params, &source, on_query, cancel)?;
    Ok(RefineRun {
        results,
        skipped,
        wifi,
        warnings,
    })
}

/// `timtam refine`'s JSON.
#[derive(Clone, Debug, Serialize)]
pub struct RefineReport {
    pub format: &'static str,
    pub map: String,
    pub survey: String,
    pub params: Params,
    pub coarse_mode: CoarseMode,
    /// The two-stage figures; null unless the coarse stage is Wi-Fi.
    pub two_stage: Option<TwoStageSummary>,
    pub results: Vec<QueryResult>,
    pub skipped_frames: Vec<SkippedFrame>,
}

impl RefineReport {
    pub fn new(
        map: String,
        survey: &Survey,
        label: String,
        params: &Params,
        mode: CoarseMode,
        run: RefineRun,
    ) -> Self {
        RefineReport {
            format: REFINE_FORMAT,
            map,
            survey: label,
            params: params.clone(),
            coarse_mode: mode,
            two_stage: run.two_stage(survey),
            results: run.results,
            skipped_frames: run.skipped,
        }
    }
}

/// `timtam eval`'s JSON: the summary of spec §4.5 with the run it summarises.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub format: &'static str,
    pub survey: String,
    #[serde(flatten)]
    pub summary: Summary,
    pub score: ScoreKind,
    pub confidence: ConfidenceKind,
    pub build_s: f64,
    /// The map's reference poses against their ground truth ("none" without it).
    #[serde(serialize_with = "or_none")]
    pub reference_pose_error_m: Option<pipeline::PoseError>,
    #[serde(serialize_with = "or_none")]
    pub refine_ms_per_query: Option<MeanMedian>,
    pub skipped_frames: Vec<SkippedFrame>,
    pub coarse_mode: CoarseMode,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub two_stage: Option<TwoStageSummary>,
    pub params: Params,
    pub results: Vec<QueryResult>,
}

/// An evaluation, with the map it refined against (for the plots).
pub struct Evaluation {
    pub report: EvalReport,
    pub map: RefineMap,
    /// Problems that did not stop the evaluation (the reference poses', the Wi-Fi
    /// scene's).
    pub warnings: Vec<String>,
}

/// Builds the map of `survey` in memory, refines every query (see [`refine_survey`])
/// and summarises the results against ground truth.
pub fn evaluate_survey(
    survey: &Survey,
    label: String,
    params: &Params,
    coarse: &CoarseSpec,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    on_query: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<Evaluation, JobError> {
    let start = Instant::now();
    let (mut built, poses) = pipeline::build_in_memory(survey, params, on_frame, cancel)?;
    let build_s = start.elapsed().as_secs_f64();
    let mut skipped = built.skipped.clone();
    let map =
        RefineMap::from_built(&mut built, params.mosaic.resolution_m).map_err(JobError::Mosaic)?;
    let run = refine_survey(survey, &map, params, coarse, on_query, cancel)?;
    let two_stage = run.two_stage(survey);
    skipped.extend(run.skipped);
    let summary = pipeline::evaluate_results(&run.results);
    let times: Vec<f64> = run.results.iter().map(|r| r.time_ms).collect();
    let t = Stats::of(&times);
    Ok(Evaluation {
        report: EvalReport {
            format: EVAL_FORMAT,
            survey: label,
            summary,
            score: params.refine.score,
            confidence: params.refine.confidence,
            build_s,
            reference_pose_error_m: pipeline::reference_pose_error(survey, &poses),
            refine_ms_per_query: t.map(|t| MeanMedian {
                mean: t.mean,
                median: t.median,
                threads: rayon::current_num_threads(),
            }),
            skipped_frames: skipped,
            coarse_mode: coarse.mode,
            two_stage,
            params: params.clone(),
            results: run.results,
        },
        map,
        warnings: poses
            .warnings
            .iter()
            .map(|w| w.to_string())
            .chain(run.warnings)
            .collect(),
    })
}

/// The PNG plots of an evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalPlots {
    pub error_cdf: PathBuf,
    pub confidence: PathBuf,
    pub reliability: PathBuf,
    pub worst: PathBuf,
    /// Where the best fit was within [`SUCCESS_M`] of the truth but the gate did not
    /// apply it (written only when there are such queries).
    pub good_not_applied: Option<PathBuf>,
}

/// How many worst cases the worst-case plot shows.
pub const WORST_CASES: usize = 3;

/// The results with ground truth ranked worst first by the final pose's error (what
/// the vehicle was left with: a wrong fit applied, or a good one not applied and the
/// coarse pose kept), at most `n`.
pub fn worst_results(results: &[QueryResult], n: usize) -> Vec<&QueryResult> {
    ranked_by_final_error(results.iter(), n)
}

/// The results whose best fit was within [`SUCCESS_M`] of the truth but was not
/// applied (the confidence gate turned a good fit down), worst final error first, at
/// most `n`.
pub fn good_fits_not_applied(results: &[QueryResult], n: usize) -> Vec<&QueryResult> {
    ranked_by_final_error(
        results
            .iter()
            .filter(|r| !r.applied && r.refined_error_m().is_some_and(|e| e < SUCCESS_M)),
        n,
    )
}

fn ranked_by_final_error<'r>(
    results: impl Iterator<Item = &'r QueryResult>,
    n: usize,
) -> Vec<&'r QueryResult> {
    let mut ranked: Vec<(&QueryResult, f64)> =
        results.filter_map(|r| Some((r, r.error_m()?))).collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    ranked.into_iter().take(n).map(|(r, _)| r).collect()
}

/// Writes the evaluation's plots beside its JSON (`<stem>_error_cdf.png`,
/// `<stem>_confidence.png`, `<stem>_worst.png`): error CDFs of coarse and final poses,
/// confidence against the best fit's error, and the worst cases' patches. None when no
/// result has ground truth.
pub fn write_eval_plots(
    json: &Path,
    survey: &Survey,
    map: &RefineMap,
    params: &Params,
    results: &[QueryResult],
) -> Result<Option<EvalPlots>, FormatError> {
    use crate::plots;
    let stem = json
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "eval".into());
    let dir = json.parent().unwrap_or(Path::new("."));
    let with_gt: Vec<&QueryResult> = results.iter().filter(|r| r.gt.is_some()).collect();
    if with_gt.is_empty() {
        return Ok(None);
    }
    let errors = |e: fn(&QueryResult) -> Option<f64>| -> Vec<f64> {
        with_gt.iter().filter_map(|r| e(r)).collect()
    };
    let coarse = errors(QueryResult::coarse_error_m);
    let final_ = errors(QueryResult::error_m);
    let title = format!(
        "POSITION ERROR, {} QUERIES ({})",
        with_gt.len(),
        params.refine.score.name().to_uppercase()
    );
    let error_cdf = dir.join(format!("{stem}_error_cdf.png"));
    plots::error_cdf(
        &error_cdf,
        &title,
        &[
            ("COARSE", &coarse, plots::RED),
            ("FINAL", &final_, plots::GREEN),
        ],
    )?;
    let points: Vec<(f64, f64, bool)> = with_gt
        .iter()
        .filter_map(|r| Some((r.refined_error_m()?, r.confidence, r.applied)))
        .collect();
    let confidence = dir.join(format!("{stem}_confidence.png"));
    plots::confidence_vs_error(
        &confidence,
        "CONFIDENCE AGAINST ERROR",
        &points,
        params.refine.threshold,
        SUCCESS_M,
    )?;
    let evaluated = pipeline::evaluate_results(results);
    let reliability = dir.join(format!("{stem}_reliability.png"));
    plots::reliability(
        &reliability,
        &format!(
            "RELIABILITY OF THE {} CONFIDENCE",
            params.refine.confidence.name().to_uppercase()
        ),
        &evaluated.reliability,
    )?;
    let patches = |picked: Vec<&QueryResult>| -> Vec<plots::WorstCase> {
        picked
            .into_iter()
            .filter_map(|r| pipeline::best_fit_patches(survey, map, params, r))
            .collect()
    };
    let worst = dir.join(format!("{stem}_worst.png"));
    plots::worst_cases(&worst, &patches(worst_results(results, WORST_CASES)))?;
    let good = patches(good_fits_not_applied(results, WORST_CASES));
    let good_not_applied = if good.is_empty() {
        None
    } else {
        let path = dir.join(format!("{stem}_good_not_applied.png"));
        plots::worst_cases(&path, &good)?;
        Some(path)
    };
    Ok(Some(EvalPlots {
        error_cdf,
        confidence,
        reliability,
        worst,
        good_not_applied,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;

    fn result(id: &str, refined_off_m: f64, final_off_m: f64) -> QueryResult {
        QueryResult {
            frame_id: id.into(),
            level: None,
            coarse: Pose2::new(0.5, 0.0, 0.0),
            coarse_source: "survey".into(),
            refined: Pose2::new(refined_off_m, 0.0, 0.0),
            final_pose: Pose2::new(final_off_m, 0.0, 0.0),
            applied: refined_off_m == final_off_m,
            score: Some(1.0),
            confidence: 0.5,
            gt: Some(Pose2::IDENTITY),
            window: [1.0, 0.5, 0.05],
            time_ms: 1.0,
            fit: Default::default(),
            second_look: false,
            reason: None,
            tracked: None,
        }
    }

    #[test]
    fn worst_results_rank_by_the_final_error() {
        let mut no_gt = result("q3", 9.0, 9.0);
        no_gt.gt = None;
        let results = [
            result("q0", 0.01, 0.01),
            result("q1", 0.3, 0.5),
            result("q2", 0.2, 0.2),
            // A good fit turned down: the coarse pose, 0.74 m off, was kept.
            result("q4", 0.0047, 0.74),
            no_gt,
        ];
        let ids = |picked: Vec<&QueryResult>| -> Vec<String> {
            picked.iter().map(|r| r.frame_id.clone()).collect()
        };
        assert_eq!(ids(worst_results(&results, 2)), ["q4", "q1"]);
        assert_eq!(ids(good_fits_not_applied(&results, 3)), ["q4"]);
    }

    #[test]
    fn the_eval_report_keeps_the_spec_s_keys() {
        let report = EvalReport {
            format: EVAL_FORMAT,
            survey: "s".into(),
            summary: pipeline::evaluate_results(&[result("q0", 0.01, 0.01)]),
            score: ScoreKind::Zncc,
            confidence: ConfidenceKind::Ratio,
            build_s: 1.0,
            reference_pose_error_m: None,
            refine_ms_per_query: Some(MeanMedian {
                mean: 2.0,
                median: 1.5,
                threads: 2,
            }),
            skipped_frames: Vec::new(),
            coarse_mode: CoarseMode::Survey,
            two_stage: None,
            params: Params::default(),
            results: vec![result("q0", 0.01, 0.01)],
        };
        let doc = serde_json::to_value(&report).unwrap();
        for key in [
            "format",
            "survey",
            "queries",
            "applied",
            "harmful",
            "coarse_error_m",
            "refined_error_m",
            "final_error_m",
            "mean_error_reduction",
            "confidence_auc",
            "heading_error_deg",
            "build_s",
            "refine_ms_per_query",
            "skipped_frames",
            "params",
            "results",
        ] {
            assert!(doc.get(key).is_some(), "no `{key}` in {doc}");
        }
        assert_eq!(doc["score"], "zncc");
        assert_eq!(doc["coarse_mode"], "survey");
        assert!(doc.get("two_stage").is_none());
        assert_eq!(
            doc["results"][0]["final"],
            serde_json::json!([0.01, 0.0, 0.0])
        );
        assert_eq!(doc["refine_ms_per_query"]["median"], 1.5);
        assert_eq!(doc["refine_ms_per_query"]["threads"], 2);
    }
}
