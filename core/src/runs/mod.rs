//! Maps from several survey runs of one mine (spec §4.7). Runs with anchors or markers
//! are placed by them; a run without is registered to the map of the runs placed
//! before it ([`register`]), its confident registrations becoming automatic anchors
//! of its pose solve. Each run's mosaic is then compared with the map and merged into
//! it ([`change`]): new ground extends the map, and where the ceiling changed the later
//! run's appearance replaces the old.

pub mod change;
pub mod register;

use crate::anchors::ReferencePoses;
pub use crate::map::{AnchorCounts, RegistrationCounts, RunEntry};
use crate::mosaic::{BuildOptions, BuildProgress, BuildStage, BuiltMap, build_mosaics};
use crate::params::Params;
use crate::pipeline::JobError;
use crate::survey::{Anchor, SkippedFrame, Survey};
pub use change::Change;
pub use register::{InitialPose, RunRegistration, initial_pose_sigma, start_frame};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};

/// One run to build, with what an operator set for it.
pub struct RunInput<'a> {
    pub survey: &'a Survey,
    /// The run's manual anchors (the survey's, or a studio's edits).
    pub anchors: Vec<Anchor>,
    /// Where an operator placed one of its frames, for a run with no coarse estimates.
    pub initial_pose: Option<InitialPose>,
    /// Automatic anchors a reviewer rejected, by frame id.
    pub rejected_automatic: BTreeSet<String>,
    /// A reviewer's decisions on the edges of the run's own pose solve.
    pub edge_reviews: crate::anchors::EdgeReviews,
    /// Surveyed markers a reviewer left out of the run's solve, by id.
    pub rejected_markers: BTreeSet<u32>,
}

impl<'a> RunInput<'a> {
    /// A run with the survey's own anchors and nothing set by an operator.
    pub fn of(survey: &'a Survey) -> Self {
        Self {
            survey,
            anchors: survey.all_anchors(),
            initial_pose: None,
            rejected_automatic: BTreeSet::new(),
            edge_reviews: Default::default(),
            rejected_markers: BTreeSet::new(),
        }
    }

    /// Whether the run places itself: it has anchors or surveyed markers.
    pub fn anchored(&self) -> bool {
        !self.anchors.is_empty() || !self.survey.markers.is_empty()
    }
}

/// What became of one run.
#[derive(Clone, Debug)]
pub struct RunOutcome {
    /// The survey folder, as given.
    pub survey: String,
    pub name: String,
    pub frames_used: usize,
    pub anchors: AnchorCounts,
    /// Registered to the map of the runs before it (a run placed by its own anchors,
    /// or the first run, is not).
    pub registered: bool,
    /// In the map (a run that could not be registered is left out).
    pub placed: bool,
    /// Its reference poses, where placed.
    pub poses: Option<ReferencePoses>,
    /// What registering it did, where it was registered.
    pub registration: Option<RunRegistration>,
    /// Area it added to the map, m².
    pub new_area_m2: f64,
    /// Area it shares with the map before it, m².
    pub overlap_m2: f64,
    /// Of the pixels it shares with the map, the fraction that conflict.
    pub conflict: f64,
    /// Why it was left out, or how it was placed.
    pub message: String,
    pub skipped: Vec<SkippedFrame>,
}

impl RunOutcome {
    pub fn entry(&self) -> RunEntry {
        RunEntry {
            survey: self.survey.clone(),
            name: self.name.clone(),
            frames_used: self.frames_used,
            anchors: self.anchors,
            registered: self.registered,
            placed: self.placed,
            new_area_m2: round3(self.new_area_m2),
            overlap_m2: round3(self.overlap_m2),
            message: self.message.clone(),
            registration: self.registration.as_ref().map(|r| RegistrationCounts {
                tried: r.tried,
                confident: r.confident,
                inconsistent: r.inconsistent,
                frames_per_s: round3(r.frames_per_s),
            }),
        }
    }
}

fn round3(v: f64) -> f64 {
    (v * 1e3).round() / 1e3
}

/// A map of several runs, in memory.
pub struct RunsBuild {
    pub built: BuiltMap,
    /// One per input, in the order given.
    pub runs: Vec<RunOutcome>,
    pub changes: Vec<Change>,
}

/// The order runs are placed in: the given order, except that runs with anchors or
/// markers come before runs without (a run without can only be registered to a map).
/// Where no run has anchors, the first given is placed on its own odometry.
pub fn placement_order(inputs: &[RunInput]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..inputs.len())
        .filter(|&k| inputs[k].anchored())
        .collect();
    order.extend((0..inputs.len()).filter(|&k| !inputs[k].anchored()));
    order
}

/// Builds the map of several runs (see the module's documentation). A run that cannot
/// be registered is reported in its outcome and left out; the build fails only when no
/// run could be placed.
pub fn build_runs_in_memory(
    inputs: &[RunInput],
    params: &Params,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<RunsBuild, JobError> {
    let mut outcomes: Vec<Option<RunOutcome>> = (0..inputs.len()).map(|_| None).collect();
    let mut map = BuiltMap {
        levels: Vec::new(),
        frames_used: 0,
        skipped: Vec::new(),
    };
    let mut changes = Vec::new();
    let cell_px = ((params.change.cell_m / params.mosaic.resolution_m).round() as u32).max(1);
    for (placed_before, &k) in placement_order(inputs).iter().enumerate() {
        if cancel.load(Ordering::Relaxed) {
            return Err(JobError::Build(crate::mosaic::BuildError::Cancelled));
        }
        let input = &inputs[k];
        let survey = input.survey;
        let mut outcome = RunOutcome {
            survey: survey.root.display().to_string(),
            name: survey.manifest.name.clone(),
            frames_used: 0,
            anchors: AnchorCounts {
                manual: input.anchors.len(),
                ..Default::default()
            },
            registered: false,
            placed: false,
            poses: None,
            registration: None,
            new_area_m2: 0.0,
            overlap_m2: 0.0,
            conflict: 0.0,
            message: String::new(),
            skipped: survey.skipped_frames(crate::survey::Role::Reference),
        };
        let progress = std::sync::Mutex::new(&mut *on_frame);
        let report = |stage: BuildStage, done: usize, total: usize| {
            crate::pipeline::stage_progress(&progress, stage, done, total)
        };
        let mut anchors = input.anchors.clone();
        if placed_before > 0 && !input.anchored() {
            // The later run's frames are refined against the map with the queries' gate.
            if let Err(e) = crate::gate::check(params, None) {
                outcome.message = format!("not registered to the map: parameters: {e}");
                outcomes[k] = Some(outcome);
                continue;
            }
            let mut registration = register::register_run(
                survey,
                &mut map.levels,
                input.initial_pose.as_ref(),
                params,
                &|done, total| report(BuildStage::RunToMap, done, total),
                cancel,
            );
            let noise = crate::anchors::AdjustmentNoise::default();
            register::drop_inconsistent(
                &mut registration,
                &|a| {
                    crate::anchors::solve_reference_poses(&survey.frames, a, &noise)
                        .world_from_vehicle
                },
                survey,
                &input.rejected_automatic,
            );
            let automatic = registration.anchors(&input.rejected_automatic);
            if automatic.len() < register::MIN_AUTOMATIC {
                outcome.message = not_registered_message(&registration, automatic.len());
                outcome.registration = Some(registration);
                outcomes[k] = Some(outcome);
                continue;
            }
            outcome.registered = true;
            outcome.anchors.automatic = automatic.len();
            outcome.message = format!(
                "registered to the map: {} of {} frames tried became automatic anchors",
                automatic.len(),
                registration.tried
            );
            anchors.extend(automatic);
            outcome.registration = Some(registration);
        } else if input.anchored() {
            outcome.message = "placed by its own anchors".into();
        } else {
            outcome.message = "placed on its own odometry: no run has anchors".into();
        }
        let poses = crate::pipeline::solve_poses(
            survey,
            &anchors,
            &input.edge_reviews,
            &input.rejected_markers,
            params,
            &report,
            cancel,
            None,
        );
        outcome.anchors.marker = poses.markers.as_ref().map_or(0, |m| m.anchors_used());
        let options = BuildOptions::new(params.mosaic.clone());
        let mut built = build_mosaics(survey, &poses, &options, on_frame, cancel)?;
        outcome.skipped.extend(poses.skipped.iter().cloned());
        outcome.skipped.append(&mut built.skipped);
        outcome.frames_used = built.frames_used;
        outcome.placed = built.frames_used > 0;
        for mut level in built.levels.into_iter().filter(|l| l.frames_added > 0) {
            match map.levels.iter_mut().find(|m| m.level == level.level) {
                Some(existing) => {
                    let comparison = change::compare(existing, &mut level, k, &params.change)
                        .map_err(tiles_error)?;
                    outcome.new_area_m2 += comparison.new_area_m2;
                    outcome.overlap_m2 += comparison.overlap_m2;
                    outcome.conflict = outcome.conflict.max(comparison.conflict);
                    change::merge(existing, &mut level, &comparison.replace, cell_px)
                        .map_err(tiles_error)?;
                    if !comparison.changes.is_empty() {
                        change::mark_changes(existing, &comparison, k, cell_px);
                    }
                    changes.extend(comparison.changes);
                }
                None => {
                    outcome.new_area_m2 +=
                        change::valid_area_m2(&mut level).map_err(tiles_error)?;
                    map.levels.push(level);
                }
            }
        }
        map.frames_used += built.frames_used;
        outcome.poses = Some(poses);
        outcomes[k] = Some(outcome);
    }
    let runs: Vec<RunOutcome> = outcomes.into_iter().flatten().collect();
    for r in &runs {
        map.skipped.extend(r.skipped.iter().cloned());
    }
    if map.frames_used == 0 {
        let why = runs
            .iter()
            .map(|r| format!("{}: {}", r.survey, r.message))
            .collect::<Vec<_>>()
            .join("; ");
        return Err(JobError::NothingToBuild(why));
    }
    Ok(RunsBuild {
        built: map,
        runs,
        changes,
    })
}

fn tiles_error(e: std::io::Error) -> JobError {
    JobError::Build(crate::mosaic::BuildError::Tiles(e))
}

/// Why a run was left out, for its outcome and the build's warnings.
fn not_registered_message(registration: &RunRegistration, kept: usize) -> String {
    let best = registration
        .best()
        .map(|b| {
            format!(
                ", the best {} at confidence {:.3}",
                b.frame_id, b.confidence
            )
        })
        .unwrap_or_default();
    format!(
        "not registered, left out of the map: {} of {} frames tried matched the map confidently ({} needed{best}); check that it is a run of the same mine, or give it anchors, markers or an initial pose",
        kept,
        registration.tried,
        register::MIN_AUTOMATIC
    )
}

/// What a build of several runs did.
pub struct RunsReport {
    pub manifest: crate::map::MapManifest,
    pub runs: Vec<RunOutcome>,
    pub changes: Vec<Change>,
    pub build_s: f64,
    pub skipped: Vec<SkippedFrame>,
}

/// Builds the map of several runs into `out`: `map.json` with `runs` and `changes`,
/// each level's layers with its `change` layer, `reference_poses.csv` and
/// `pose_graph.csv` of every run (with a `run` column), and `registration.csv` with
/// every frame of a registered run tried against the map. Written as one transaction:
/// a failed build leaves the previous map as it was.
pub fn build_runs_map(
    inputs: &[RunInput],
    params: &Params,
    out: &std::path::Path,
    on_frame: &mut (dyn FnMut(&BuildProgress) + Send),
    cancel: &AtomicBool,
) -> Result<RunsReport, JobError> {
    let start = std::time::Instant::now();
    let mut build = build_runs_in_memory(inputs, params, on_frame, cancel)?;
    let build_s = start.elapsed().as_secs_f64();
    let mut poses_csv = String::from("frame_id,x,y,theta,run\n");
    let mut graph_csv = String::new();
    let mut registration_csv = String::from(
        "run,frame_id,seed,predicted_x,predicted_y,predicted_theta,refined_x,refined_y,refined_theta,confidence,aligned,sigma_m,sigma_rad,anchor,reason\n",
    );
    let mut per_run = Vec::new();
    for (k, (input, run)) in inputs.iter().zip(&build.runs).enumerate() {
        let survey = input.survey;
        if let Some(poses) = &run.poses {
            for (f, p) in survey.frames.iter().zip(&poses.world_from_vehicle) {
                if let Some(p) = p {
                    poses_csv
                        .push_str(&format!("{},{},{},{},{k}\n", f.frame_id, p.x, p.y, p.theta));
                }
            }
            let graph = crate::pipeline::pose_graph_csv(poses);
            let mut lines = graph.lines();
            if let Some(header) = lines.next()
                && graph_csv.is_empty()
            {
                graph_csv.push_str(header);
                graph_csv.push_str(",run\n");
            }
            for line in lines {
                graph_csv.push_str(&format!("{line},{k}\n"));
            }
        }
        if let Some(r) = &run.registration {
            for f in &r.frames {
                registration_csv.push_str(&format!(
                    "{k},{},{},{:.5},{:.5},{:.6},{:.5},{:.5},{:.6},{:.4},{},{:.5},{:.5},{},{}\n",
                    f.frame_id,
                    f.seed,
                    f.predicted.x,
                    f.predicted.y,
                    f.predicted.theta,
                    f.refined.x,
                    f.refined.y,
                    f.refined.theta,
                    f.confidence,
                    f.aligned,
                    f.sigma[0],
                    f.sigma[1],
                    f.anchor,
                    csv_text(f.reason.as_deref().unwrap_or(""))
                ));
            }
        }
        per_run.push(serde_json::json!({
            "survey": run.survey,
            "alignment": run.poses.as_ref().map(|p| p.alignment),
            "pose_warnings": run.poses.as_ref().map(|p| p.warnings.iter().map(|w| w.to_string()).collect::<Vec<_>>()),
            "registration": run.poses.as_ref().and_then(|p| p.registration.clone()),
            "reference_pose_error_m": run.poses.as_ref().and_then(|p| crate::pipeline::reference_pose_error(survey, p)),
            "conflict": run.conflict,
        }));
    }
    let entries: Vec<RunEntry> = build.runs.iter().map(|r| r.entry()).collect();
    let info = serde_json::json!({
        "build_s": build_s,
        "reference_poses": "reference_poses.csv",
        "pose_graph": "pose_graph.csv",
        "registration": "registration.csv",
        "placement_order": placement_order(inputs),
        "runs": per_run,
    });
    let provenance = {
        let runs: Vec<(&Survey, &[Anchor])> = inputs
            .iter()
            .map(|i| (i.survey, i.anchors.as_slice()))
            .collect();
        crate::provenance::of_runs(&runs)
    };
    let first = inputs
        .first()
        .map(|i| i.survey.root.display().to_string())
        .unwrap_or_default();
    // The map's world frame is the first run's: its control points give the grid.
    let grid = match inputs.first() {
        Some(i) => crate::plan::grid::survey_grid(i.survey, params.grid.model)?,
        None => None,
    };
    let manifest = crate::map::write_map_of_runs(
        out,
        &mut build.built,
        &first,
        params,
        info,
        Some(provenance),
        &[
            ("reference_poses.csv", poses_csv.as_bytes()),
            ("pose_graph.csv", graph_csv.as_bytes()),
            ("registration.csv", registration_csv.as_bytes()),
        ],
        &entries,
        &build.changes,
        grid.as_ref(),
    )?;
    Ok(RunsReport {
        manifest,
        skipped: build.built.skipped,
        runs: build.runs,
        changes: build.changes,
        build_s,
    })
}

/// A CSV field: quoted where it holds a comma or a quote.
fn csv_text(text: &str) -> String {
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}
