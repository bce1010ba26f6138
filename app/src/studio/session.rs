//! Work kept across restarts. The session file (`session.json` in the studio's folder)
//! names what was open last and how the map was viewed; each survey's unsaved work
//! (anchors, initial poses, runs, verdicts) is autosaved to a file of its own. Opening
//! the studio with nothing named reopens the last project or survey, and opening a
//! survey brings back its autosaved work, each saying so in Messages.

use super::Studio;
use super::project::Project;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How the map was viewed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedView {
    pub centre_in_world: [f64; 2],
    pub metres_per_point: f64,
    /// The level shown (`None`: the survey's only level).
    pub level: Option<String>,
}

/// The session file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Session {
    /// The project file open last, if the work had one.
    pub project: Option<PathBuf>,
    /// The survey open last.
    pub survey: Option<PathBuf>,
    pub view: Option<SavedView>,
}

const SESSION_FILE: &str = "session.json";

/// The view is written at most this often while it changes.
const VIEW_SAVE_INTERVAL: Duration = Duration::from_secs(5);

impl Session {
    pub fn load(dir: &Path) -> Option<Session> {
        let text = std::fs::read_to_string(dir.join(SESSION_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let text = serde_json::to_string_pretty(self)? + "\n";
        timtam_core::io::write_atomic(&dir.join(SESSION_FILE), text.as_bytes())?;
        Ok(())
    }
}

/// Where the work on `survey` is autosaved while it has no project file: one file per
/// survey folder (named by a hash of its absolute path), so opening another survey
/// never overwrites it.
pub fn autosave_file(dir: &Path, survey: &Path) -> PathBuf {
    let survey = survey
        .canonicalize()
        .unwrap_or_else(|_| survey.to_path_buf());
    // FNV-1a: stable across builds, unlike the standard library's hasher.
    let hash = survey
        .to_string_lossy()
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
    dir.join("autosave")
        .join(format!("{hash:016x}.timtam.json"))
}

fn same_path(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

impl Studio {
    /// Opens what the last session had open (its project, else its survey with its
    /// autosaved work) and its view. `false` where there is nothing to reopen.
    pub fn restore_last_session(&mut self) -> bool {
        let Some(session) = self.studio_dir.as_deref().and_then(Session::load) else {
            return false;
        };
        let opened = match (&session.project, &session.survey) {
            (Some(project), _) if project.is_file() => {
                self.open_project(project);
                true
            }
            (_, Some(survey)) if survey.is_dir() => {
                self.open_survey(survey);
                true
            }
            _ => false,
        };
        if opened {
            self.pending_view = session.view;
        }
        opened
    }

    /// The autosave file of the survey open now.
    pub(super) fn autosave_for(&self, survey: &Path) -> Option<PathBuf> {
        Some(autosave_file(self.studio_dir.as_deref()?, survey))
    }

    /// After opening `survey` afresh: its autosaved work, if any, replaces the empty
    /// project. Returns whether it did.
    pub(super) fn restore_autosave(&mut self, survey: &Path) -> bool {
        // Its own autosave file, else the single one older versions kept.
        let legacy = self
            .studio_dir
            .as_deref()
            .map(|d| d.join("autosave.timtam.json"));
        let Some(path) = self
            .autosave_for(survey)
            .into_iter()
            .chain(legacy)
            .find(|p| p.is_file())
        else {
            return false;
        };
        match Project::load(&path) {
            Ok(project)
                if project
                    .survey
                    .as_deref()
                    .is_some_and(|s| same_path(s, survey)) =>
            {
                let (runs, anchors, poses) = (
                    project.runs.len(),
                    project.editable.anchors.len(),
                    project.editable.initial_poses.len(),
                );
                let verdicts: usize = project.editable.verdicts.values().map(|v| v.len()).sum();
                self.project = project;
                self.notify(format!(
                    "restored the autosaved work on this survey: {runs} runs, {verdicts} verdicts, \
                     {anchors} anchors, {poses} initial poses"
                ));
                true
            }
            Ok(_) => false,
            Err(e) => {
                self.notify_error(format!("the autosaved work was not restored: {e:#}"));
                false
            }
        }
    }

    /// What is open and how it is viewed, as the session file keeps it.
    pub fn session(&self) -> Session {
        Session {
            project: self.project_path.clone(),
            survey: self.project.survey.clone(),
            view: Some(SavedView {
                centre_in_world: self.view.centre_in_world,
                metres_per_point: self.view.metres_per_point,
                level: self.level_name(),
            }),
        }
    }

    /// Writes the session file (now, or with `only_if_due` when the view changed and
    /// the last write is old enough).
    pub fn save_session(&mut self, only_if_due: bool) {
        let Some(dir) = self.studio_dir.clone() else {
            return;
        };
        let session = self.session();
        if session.survey.is_none() || self.pending_view.is_some() {
            return;
        }
        if only_if_due
            && (self.saved_session.as_ref() == Some(&session)
                || self
                    .session_saved_at
                    .is_some_and(|t| t.elapsed() < VIEW_SAVE_INTERVAL))
        {
            return;
        }
        match session.save(&dir) {
            Ok(()) => {
                self.saved_session = Some(session);
                self.session_saved_at = Some(Instant::now());
            }
            Err(e) => self.notify_error(format!("saving the session: {e:#}")),
        }
    }

    /// Puts back a restored view once the map it looks at has its levels.
    pub(super) fn apply_pending_view(&mut self) {
        let Some(view) = &self.pending_view else {
            return;
        };
        if self.map.levels.is_empty() {
            return;
        }
        if let Some(i) = self.level_index(&view.level) {
            self.level = i;
        }
        self.view.centre_in_world = view.centre_in_world;
        self.view.metres_per_point = view.metres_per_point.clamp(1e-4, 50.0);
        self.fit_pending = false;
        // The restored view stands once the registered map replaces the first look.
        self.refit_after_preview = false;
        self.pending_view = None;
    }
}
