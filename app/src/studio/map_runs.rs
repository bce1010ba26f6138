//! Maps from several runs in the studio: later surveys of the same mine added to the
//! project (File ▸ Add run…, or a survey folder dropped onto the window while the
//! window of runs is open), built into
//! one map with the survey (each later run registered to the map before it), and what
//! became of each: its anchors by source, its automatic anchors for review, the
//! changes found. The window that shows it is `panels::map_runs`.

use super::Studio;
use super::project::{EditKind, MapRun};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use timtam_core::Survey;
use timtam_core::runs::{Change, RunOutcome};

/// What the studio holds of the map's runs besides the project's list.
#[derive(Default)]
pub struct MapRunsState {
    /// The later runs' surveys, read once (by a build's job), by folder.
    pub surveys: BTreeMap<PathBuf, Arc<Survey>>,
    /// Later runs whose survey could not be read, with why, by folder.
    pub unreadable: BTreeMap<PathBuf, String>,
    /// The last build of several runs: one outcome per run (the survey first), and
    /// the changes.
    pub outcome: Option<(Vec<RunOutcome>, Vec<Change>)>,
    /// The "Runs of the map" window is open.
    pub show: bool,
    /// The run (index in the project's list) whose start the Initial pose tool
    /// places next, instead of a query's.
    pub placing_start: Option<usize>,
}

impl Studio {
    /// The later runs that are in the map, with their surveys where already read (the
    /// build's job reads the others, off the interface's thread).
    fn shown_map_runs(&self) -> Vec<(Option<Arc<Survey>>, MapRun)> {
        self.project
            .editable
            .map_runs
            .iter()
            .filter(|r| r.shown)
            .map(|r| (self.map_runs.surveys.get(&r.survey).cloned(), r.clone()))
            .collect()
    }

    /// Starts the build of the survey with its later runs, where it has any in the
    /// map; false where it has none (the survey is built alone, as before).
    pub fn start_runs_build(&mut self) -> bool {
        if !self.project.editable.map_runs.iter().any(|r| r.shown) {
            self.map_runs.outcome = None;
            return false;
        }
        let Some(survey) = self.curated_survey() else {
            return false;
        };
        let runs = self.shown_map_runs();
        self.pending_pose_inputs = None;
        let e = &self.project.editable;
        let main_inputs = (e.anchors.clone(), e.reviews(), e.rejected_markers.clone());
        self.jobs
            .build_runs(survey, main_inputs, runs, e.params.clone());
        true
    }

    /// Adds the survey at `path` as a later run of the map and rebuilds (the build reads
    /// it, and says so).
    pub fn add_map_run(&mut self, path: &Path) {
        let same =
            |a: &Path, b: &Path| std::fs::canonicalize(a).ok() == std::fs::canonicalize(b).ok();
        if self.survey.as_ref().is_some_and(|s| same(&s.root, path))
            || self
                .project
                .editable
                .map_runs
                .iter()
                .any(|r| same(&r.survey, path))
        {
            self.notify_error(format!("{} is already a run of this map", path.display()));
            return;
        }
        if self.survey.is_none() {
            self.notify_error("open a survey first: a later run is registered to its map".into());
            return;
        }
        if !path.join("survey.json").is_file() {
            self.notify_error(format!(
                "{} is not a survey folder: it has no survey.json",
                path.display()
            ));
            return;
        }
        self.notify(format!(
            "adding run {}: {}",
            self.project.editable.map_runs.len() + 2,
            path.display()
        ));
        let run = MapRun {
            survey: path.to_path_buf(),
            shown: true,
            rejected_automatic: Default::default(),
            initial_pose: None,
        };
        self.map_runs.unreadable.remove(path);
        self.map_runs.show = true;
        self.edit(EditKind::MapRuns, "Add run", |e| e.map_runs.push(run));
    }

    /// Takes the later runs' surveys a build's job read: kept for the next builds and
    /// the window's names; one that could not be read is said and listed.
    pub fn run_surveys_read(&mut self, read: Vec<(PathBuf, Result<Arc<Survey>, String>)>) {
        for (path, survey) in read {
            // "run N" where it is still in the list, its folder where it was removed.
            let index = self
                .project
                .editable
                .map_runs
                .iter()
                .position(|r| r.survey == path)
                .map_or_else(|| path.display().to_string(), |i| (i + 2).to_string());
            match survey {
                Ok(survey) => {
                    self.notify(format!(
                        "read run {index}: {} ({} frames)",
                        survey.manifest.name,
                        survey.frames.len()
                    ));
                    self.map_runs.unreadable.remove(&path);
                    self.map_runs.surveys.insert(path, survey);
                }
                Err(e) => {
                    self.notify_error(format!("run {index}: {e}"));
                    self.map_runs.unreadable.insert(path, e);
                }
            }
        }
    }

    /// Takes what a build of several runs found.
    pub fn runs_built(&mut self, runs: Vec<RunOutcome>, changes: Vec<Change>) {
        for (k, run) in runs.iter().enumerate().skip(1) {
            let text = format!("run {}: {}", k + 1, run.message);
            if run.placed {
                self.notify(text);
            } else {
                self.notify_error(text);
            }
        }
        if !changes.is_empty() {
            let n = changes.len();
            self.notify(format!(
                "{n} {} between runs (View > Runs of the map)",
                if n == 1 { "change" } else { "changes" }
            ));
        }
        self.map_runs.outcome = Some((runs, changes));
    }

    /// Rejects (or brings back) run `index`'s automatic anchor at `frame_id`.
    pub fn review_automatic_anchor(&mut self, index: usize, frame_id: &str, reject: bool) {
        let label = if reject {
            format!("Reject automatic anchor {frame_id}")
        } else {
            format!("Restore automatic anchor {frame_id}")
        };
        self.edit(EditKind::MapRuns, &label, |e| {
            if let Some(run) = e.map_runs.get_mut(index) {
                if reject {
                    run.rejected_automatic.insert(frame_id.to_string());
                } else {
                    run.rejected_automatic.remove(frame_id);
                }
            }
        });
    }

    /// The frame that run `index`'s start places (its first reference frame), with its
    /// level; `None` where the run's survey is not loaded or has no such frame.
    pub fn run_start_frame(&self, index: usize) -> Option<(String, Option<String>)> {
        let run = self.project.editable.map_runs.get(index)?;
        let survey = self.map_runs.surveys.get(&run.survey)?;
        timtam_core::runs::start_frame(survey).map(|f| (f.frame_id.clone(), f.level.clone()))
    }

    /// Arms the Initial pose tool to place the start of run `index`: the next click (or
    /// press and drag, for the heading) on the map sets where its first frame is.
    pub fn begin_placing_run_start(&mut self, index: usize) {
        let Some((frame_id, level)) = self.run_start_frame(index) else {
            self.notify_error(format!(
                "run {} has no reference frame with odometry to place",
                index + 2
            ));
            return;
        };
        self.map_runs.placing_start = Some(index);
        self.tool = super::canvas::Tool::InitialPose;
        let level = level.map(|l| format!(" on level {l}")).unwrap_or_default();
        self.notify(format!(
            "place run {}'s first frame {frame_id}{level}: press where it is on the map and drag towards its heading",
            index + 2
        ));
    }

    /// Sets run `index`'s start at `p_in_world` with heading `theta` (the Initial pose
    /// tool's placement while a run's start is armed); the run registers again from it.
    pub fn place_run_start(&mut self, index: usize, p_in_world: [f64; 2], theta: f64) {
        let Some((frame_id, level)) = self.run_start_frame(index) else {
            self.map_runs.placing_start = None;
            return;
        };
        if let Err(refusal) =
            self.check_same_level(&format!("run {}'s frame {frame_id}", index + 2), &level)
        {
            self.notify_error(refusal);
            return;
        }
        self.map_runs.placing_start = None;
        let pose = [p_in_world[0], p_in_world[1], theta];
        self.edit(
            EditKind::MapRuns,
            &format!("Place start of run {}", index + 2),
            |e| {
                if let Some(run) = e.map_runs.get_mut(index) {
                    run.initial_pose = Some((frame_id.clone(), pose));
                }
            },
        );
    }

    /// Takes back run `index`'s start (undoable): it registers from its coarse
    /// estimates again, where it has any.
    pub fn clear_run_start(&mut self, index: usize) {
        self.edit(
            EditKind::MapRuns,
            &format!("Clear start of run {}", index + 2),
            |e| {
                if let Some(run) = e.map_runs.get_mut(index) {
                    run.initial_pose = None;
                }
            },
        );
    }

    /// The outcome of the later run at `index` of the project's list, where built.
    pub fn map_run_outcome(&self, index: usize) -> Option<&RunOutcome> {
        let run = self.project.editable.map_runs.get(index)?;
        let (outcomes, _) = self.map_runs.outcome.as_ref()?;
        outcomes
            .iter()
            .skip(1)
            .find(|o| Path::new(&o.survey) == run.survey)
    }
}
