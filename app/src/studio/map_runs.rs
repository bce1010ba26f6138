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
    /// The later runs' surveys, loaded once, by folder.
    pub surveys: BTreeMap<PathBuf, Arc<Survey>>,
    /// The last build of several runs: one outcome per run (the survey first), and
    /// the changes.
    pub outcome: Option<(Vec<RunOutcome>, Vec<Change>)>,
    /// The "Runs of the map" window is open.
    pub show: bool,
}

impl Studio {
    /// The later runs that are in the map, with their surveys (loaded where needed;
    /// one that cannot be loaded is said and left out).
    fn shown_map_runs(&mut self) -> Vec<(Arc<Survey>, MapRun)> {
        let runs: Vec<MapRun> = self
            .project
            .editable
            .map_runs
            .iter()
            .filter(|r| r.shown)
            .cloned()
            .collect();
        let mut out = Vec::new();
        for run in runs {
            match self.map_run_survey(&run.survey) {
                Ok(survey) => out.push((survey, run)),
                Err(e) => self.notify_error(e),
            }
        }
        out
    }

    fn map_run_survey(&mut self, path: &Path) -> Result<Arc<Survey>, String> {
        if let Some(s) = self.map_runs.surveys.get(path) {
            return Ok(s.clone());
        }
        let survey = Survey::load(path)
            .map(Arc::new)
            .map_err(|e| format!("run {}: {e}", path.display()))?;
        self.map_runs
            .surveys
            .insert(path.to_path_buf(), survey.clone());
        Ok(survey)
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
        self.jobs.build_runs(
            survey,
            self.project.editable.anchors.clone(),
            runs,
            self.project.editable.params.clone(),
        );
        true
    }

    /// Adds the survey at `path` as a later run of the map and rebuilds.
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
        match self.map_run_survey(path) {
            Ok(survey) => {
                self.notify(format!(
                    "added run {}: {} ({} frames)",
                    self.project.editable.map_runs.len() + 2,
                    survey.manifest.name,
                    survey.frames.len()
                ));
                let run = MapRun {
                    survey: path.to_path_buf(),
                    shown: true,
                    rejected_automatic: Default::default(),
                    initial_pose: None,
                };
                self.map_runs.show = true;
                self.edit(EditKind::MapRuns, "Add run", |e| e.map_runs.push(run));
            }
            Err(e) => self.notify_error(e),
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
