//! The studio's project file (`timtam-project/1`): which survey, the operator's anchors
//! and initial poses, the parameters, refinement runs and reviewers' verdicts. Saved
//! atomically; every edit is autosaved, so a crash loses at most the edit in progress.
//! Also the undo/redo history of edits and the recent-files list.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use timtam_core::params::Params;
use timtam_core::pipeline::QueryResult;
use timtam_core::survey::Anchor;

pub const PROJECT_FORMAT: &str = "timtam-project/1";

/// A reviewer's judgement of one refinement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VerdictKind {
    Correct,
    Wrong,
    NeedsResurvey,
}

impl VerdictKind {
    pub const ALL: [VerdictKind; 3] = [
        VerdictKind::Correct,
        VerdictKind::Wrong,
        VerdictKind::NeedsResurvey,
    ];

    pub fn label(&self) -> &'static str {
        match self {
            VerdictKind::Correct => "Correct",
            VerdictKind::Wrong => "Wrong",
            VerdictKind::NeedsResurvey => "Needs re-survey",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub kind: VerdictKind,
    #[serde(default)]
    pub note: String,
}

/// One "Refine queries" run: its parameters, results, and the verdicts given to them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub name: String,
    pub params: Params,
    pub results: Vec<QueryResult>,
    #[serde(default)]
    pub skipped: Vec<timtam_core::survey::SkippedFrame>,
    /// By frame id.
    #[serde(default)]
    pub verdicts: BTreeMap<String, Verdict>,
}

/// What the user edits; undo and redo restore whole copies of it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Editable {
    /// The anchors used for the reference poses (seeded from the survey's own).
    pub anchors: Vec<Anchor>,
    /// Operator's initial poses for query frames, by frame id: `[x, y, theta]`.
    pub initial_poses: BTreeMap<String, [f64; 3]>,
    pub params: Params,
    /// A reviewer's rejected and accepted edges of the pose solve.
    #[serde(default)]
    pub edge_reviews: Vec<EdgeReviewEntry>,
    /// Frames left out of the map (seeded from the survey's `exclusions.csv`).
    #[serde(default)]
    pub exclusions: Option<Vec<timtam_core::survey::Exclusion>>,
    /// `no_map` and `no_match` polygons (seeded from the survey's `masks.geojson`).
    #[serde(default)]
    pub masks: Option<Vec<timtam_core::survey::Mask>>,
    /// Surveyed markers a reviewer left out of the solve, by id.
    #[serde(default, skip_serializing_if = "BTreeSet::is_empty")]
    pub rejected_markers: BTreeSet<u32>,
    /// Later runs of the same mine that the map is built from too, in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub map_runs: Vec<MapRun>,
    /// Verdicts by run index, then frame id (stored in the file with their runs).
    #[serde(skip)]
    pub verdicts: BTreeMap<usize, BTreeMap<String, Verdict>>,
}

/// A later run of the map (another survey of the same mine), as the project stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapRun {
    /// The survey folder.
    pub survey: PathBuf,
    /// In the map (off: left out of the build, kept in the project).
    #[serde(default = "in_the_map")]
    pub shown: bool,
    /// Automatic anchors a reviewer rejected, by frame id.
    #[serde(default, skip_serializing_if = "BTreeSet::is_empty")]
    pub rejected_automatic: BTreeSet<String>,
    /// Where the operator placed one of its frames (frame id, `[x, y, theta]`): the
    /// start of its registration when its frames have no coarse estimates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_pose: Option<(String, [f64; 3])>,
}

fn in_the_map() -> bool {
    true
}

/// One reviewed edge, as the project file stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EdgeReviewEntry {
    pub kind: timtam_core::anchors::EdgeKind,
    pub from: String,
    pub to: String,
    pub review: timtam_core::anchors::EdgeReview,
}

impl Editable {
    /// The reviews as the pose solve takes them.
    pub fn reviews(&self) -> timtam_core::anchors::EdgeReviews {
        self.edge_reviews
            .iter()
            .map(|e| ((e.kind, e.from.clone(), e.to.clone()), e.review))
            .collect()
    }

    /// Sets (or, with `None`, clears) the review of the edge `key`.
    pub fn review_edge(
        &mut self,
        key: &(timtam_core::anchors::EdgeKind, String, String),
        review: Option<timtam_core::anchors::EdgeReview>,
    ) {
        self.edge_reviews.retain(|e| {
            (e.kind, e.from.as_str(), e.to.as_str()) != (key.0, key.1.as_str(), key.2.as_str())
        });
        if let Some(review) = review {
            self.edge_reviews.push(EdgeReviewEntry {
                kind: key.0,
                from: key.1.clone(),
                to: key.2.clone(),
                review,
            });
        }
    }
}

/// The project file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Project {
    pub format: String,
    /// The survey folder (absolute, or relative to the project file).
    pub survey: Option<PathBuf>,
    #[serde(flatten)]
    pub editable: Editable,
    #[serde(default)]
    pub runs: Vec<Run>,
    /// The mine plan opened over the map (default: the survey's `plan.dxf`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<PathBuf>,
    /// The gate the map calibrated on its own ceiling (Runs ▸ Calibrate gate), which
    /// its refinements use while the parameters it was calibrated with stand.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<timtam_core::gate::GateCalibration>,
}

impl Default for Project {
    fn default() -> Self {
        Self {
            format: PROJECT_FORMAT.into(),
            survey: None,
            editable: Editable::default(),
            runs: Vec::new(),
            plan: None,
            gate: None,
        }
    }
}

impl Project {
    pub fn load(path: &Path) -> Result<Project> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading project {}", path.display()))?;
        let mut project: Project = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a timtam project", path.display()))?;
        if project.format != PROJECT_FORMAT {
            anyhow::bail!(
                "{}: format `{}` is not {PROJECT_FORMAT}",
                path.display(),
                project.format
            );
        }
        project
            .editable
            .params
            .validate()
            .map_err(|(field, message)| {
                anyhow::anyhow!("{}: `{field}`: {message}", path.display())
            })?;
        // Verdicts live in the runs on disk; the editable copy mirrors them.
        project.editable.verdicts = project
            .runs
            .iter()
            .enumerate()
            .filter(|(_, r)| !r.verdicts.is_empty())
            .map(|(i, r)| (i, r.verdicts.clone()))
            .collect();
        if let (Some(survey), Some(dir)) = (&project.survey, path.parent())
            && survey.is_relative()
        {
            project.survey = Some(dir.join(survey));
        }
        Ok(project)
    }

    /// Writes the project atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut copy = self.clone();
        for (i, run) in copy.runs.iter_mut().enumerate() {
            run.verdicts = self.editable.verdicts.get(&i).cloned().unwrap_or_default();
        }
        let text = serde_json::to_string_pretty(&copy)? + "\n";
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        timtam_core::io::write_atomic(path, text.as_bytes())?;
        Ok(())
    }
}

/// What an edit changed, so the studio knows what to recompute.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EditKind {
    Anchors,
    /// Exclusions and masks.
    Curation,
    /// Reviews of the pose solve's edges.
    Edges,
    InitialPoses,
    /// Markers a reviewer left out or brought back.
    Markers,
    /// Runs of the map added, removed, shown or hidden; their automatic anchors
    /// reviewed; their starts placed by hand.
    MapRuns,
    Params,
    Verdicts,
}

#[derive(Clone, Debug)]
struct Step {
    kind: EditKind,
    label: String,
    before: Editable,
    after: Editable,
}

/// Undo and redo over [`Editable`] snapshots.
#[derive(Default)]
pub struct History {
    undo: Vec<Step>,
    redo: Vec<Step>,
}

impl History {
    /// Records an edit already applied (`after` is the current state).
    pub fn record(
        &mut self,
        kind: EditKind,
        label: impl Into<String>,
        before: Editable,
        after: &Editable,
    ) {
        if &before == after {
            return;
        }
        self.undo.push(Step {
            kind,
            label: label.into(),
            before,
            after: after.clone(),
        });
        self.redo.clear();
    }

    pub fn undo(&mut self, current: &mut Editable) -> Option<(EditKind, String)> {
        let step = self.undo.pop()?;
        *current = step.before.clone();
        let out = (step.kind, step.label.clone());
        self.redo.push(step);
        Some(out)
    }

    pub fn redo(&mut self, current: &mut Editable) -> Option<(EditKind, String)> {
        let step = self.redo.pop()?;
        *current = step.after.clone();
        let out = (step.kind, step.label.clone());
        self.undo.push(step);
        Some(out)
    }

    pub fn can_undo(&self) -> Option<&str> {
        self.undo.last().map(|s| s.label.as_str())
    }

    pub fn can_redo(&self) -> Option<&str> {
        self.redo.last().map(|s| s.label.as_str())
    }

    pub fn clear(&mut self) {
        self.undo.clear();
        self.redo.clear();
    }
}

/// Where the studio keeps its own files (recent list, autosave): `$TIMTAM_STUDIO_DIR`,
/// else `$XDG_CONFIG_HOME/timtam`, else `~/.config/timtam`.
pub fn studio_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("TIMTAM_STUDIO_DIR") {
        return Some(PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CONFIG_HOME") {
        return Some(PathBuf::from(d).join("timtam"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config").join("timtam"))
}

/// Recently opened surveys and projects, newest first.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecentFiles {
    pub paths: Vec<PathBuf>,
}

impl RecentFiles {
    const MAX: usize = 10;

    pub fn load(dir: Option<&Path>) -> RecentFiles {
        dir.and_then(|d| std::fs::read_to_string(d.join("recent.json")).ok())
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    pub fn push(&mut self, path: &Path) {
        let path = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        self.paths.retain(|p| p != &path);
        self.paths.insert(0, path);
        self.paths.truncate(Self::MAX);
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let text = serde_json::to_string_pretty(self)?;
        timtam_core::io::write_atomic(&dir.join("recent.json"), text.as_bytes())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use timtam_core::survey::AnchorPose;

    fn anchor(id: &str, x: f64) -> Anchor {
        Anchor {
            sigma: None,
            frame_id: id.into(),
            pose: AnchorPose {
                x,
                y: 0.0,
                theta: None,
            },
        }
    }

    #[test]
    fn undo_and_redo_restore_snapshots() {
        let mut state = Editable::default();
        let mut history = History::default();
        let before = state.clone();
        state.anchors.push(anchor("a", 1.0));
        history.record(EditKind::Anchors, "Add anchor", before, &state);
        let before = state.clone();
        state.anchors[0].pose.x = 2.0;
        history.record(EditKind::Anchors, "Move anchor", before, &state);
        assert_eq!(
            history.undo(&mut state).map(|s| s.1),
            Some("Move anchor".into())
        );
        assert_eq!(state.anchors[0].pose.x, 1.0);
        history.undo(&mut state);
        assert!(state.anchors.is_empty());
        assert!(history.undo(&mut state).is_none());
        history.redo(&mut state);
        history.redo(&mut state);
        assert_eq!(state.anchors[0].pose.x, 2.0);
        // A new edit clears the redo stack.
        history.undo(&mut state);
        let before = state.clone();
        state.anchors.clear();
        history.record(EditKind::Anchors, "Delete anchor", before, &state);
        assert!(history.can_redo().is_none());
    }

    #[test]
    fn a_project_round_trips_with_verdicts_in_its_runs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.timtam.json");
        let mut p = Project {
            survey: Some(PathBuf::from("survey")),
            ..Project::default()
        };
        p.editable.anchors.push(anchor("r1", 3.0));
        p.editable
            .initial_poses
            .insert("q1".into(), [1.0, 2.0, 0.5]);
        p.runs.push(Run {
            name: "run 1".into(),
            params: Params::default(),
            results: vec![],
            skipped: vec![],
            verdicts: BTreeMap::new(),
        });
        p.editable.verdicts.entry(0).or_default().insert(
            "q1".into(),
            Verdict {
                kind: VerdictKind::NeedsResurvey,
                note: "dust on the lens".into(),
            },
        );
        p.save(&path).unwrap();
        let back = Project::load(&path).unwrap();
        assert_eq!(back.survey, Some(dir.path().join("survey")));
        assert_eq!(back.editable.anchors, p.editable.anchors);
        assert_eq!(back.editable.initial_poses, p.editable.initial_poses);
        assert_eq!(back.editable.verdicts, p.editable.verdicts);
        assert_eq!(back.runs[0].verdicts["q1"].note, "dust on the lens");
        std::fs::write(&path, r#"{"format": "other/1"}"#).unwrap();
        assert!(Project::load(&path).is_err());
    }
}
