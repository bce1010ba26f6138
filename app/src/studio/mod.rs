//! The desktop studio (eframe, wgpu): a map canvas with layers and overlays, tools for
//! anchors, initial poses and measuring, background jobs, refinement runs with review,
//! and the Wi-Fi view. [`Studio`] is the whole state; [`Studio::ui`] paints it every
//! frame and turns input into plain-data changes. Heavy work runs in [`jobs`].

pub mod canvas;
mod curation;
pub mod dialogs;
pub mod display;
mod exchange;
pub mod focus;
pub mod import_bag;
pub mod jobs;
pub mod map_runs;
pub mod mine_plan;
mod panels;
pub mod project;
pub mod session;
pub mod style;

use canvas::{CanvasView, Overlays, Tool};
use display::{DisplayMap, LayerSettings};
use jobs::{Inspection, JobKind, JobMsg, Jobs};
pub use panels::{ParamsEditor, ResultsFilter, SortKey, Timeline};
use project::{EditKind, Editable, History, Project, RecentFiles, Run};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use timtam_core::Survey;
use timtam_core::anchors::ReferencePoses;
use timtam_core::refine::RefineMap;
use timtam_core::wifi::RssiReport;

/// A message for the user; kept so it can be read again.
#[derive(Clone, Debug)]
pub struct Notification {
    pub error: bool,
    pub text: String,
    pub at: Instant,
}

/// Everything the reference poses depend on besides the survey.
#[derive(Clone, Debug, PartialEq)]
struct PoseInputs {
    anchors: Vec<timtam_core::survey::Anchor>,
    /// Excluded frames get no pose; `no_match` masks change registrations.
    exclusions: Vec<timtam_core::survey::Exclusion>,
    masks: Vec<timtam_core::survey::Mask>,
    reviews: Vec<project::EdgeReviewEntry>,
    rejected_markers: std::collections::BTreeSet<u32>,
    register: timtam_core::params::RegisterParams,
    resolution_m: f64,
}

/// What the canvas or a table has selected.
#[derive(Clone, Debug, PartialEq)]
pub enum Selection {
    Frame(usize),
    Node(usize),
    AccessPoint(usize),
    Anchor(usize),
    Result {
        run: usize,
        index: usize,
    },
    /// An edge of the pose solve, by its review key.
    Edge((timtam_core::anchors::EdgeKind, String, String)),
    /// A surveyed marker, by id.
    Marker(u32),
}

/// The right-hand panel's tabs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tab {
    Layers,
    Parameters,
    Runs,
    WiFi,
}

impl Tab {
    pub const ALL: [Tab; 4] = [Tab::Layers, Tab::Parameters, Tab::Runs, Tab::WiFi];

    pub fn label(&self) -> &'static str {
        match self {
            Tab::Layers => "Layers",
            Tab::Parameters => "Parameters",
            Tab::Runs => "Runs",
            Tab::WiFi => "Wi-Fi",
        }
    }
}

/// The whole studio.
pub struct Studio {
    pub project: Project,
    pub project_path: Option<PathBuf>,
    /// Where edits are autosaved when the project has no file of its own yet.
    pub autosave_path: Option<PathBuf>,
    pub studio_dir: Option<PathBuf>,
    pub recent: RecentFiles,
    pub survey: Option<Arc<Survey>>,
    /// Problems of the survey as opened (file, line, field), or why it did not open.
    pub survey_problems: Vec<String>,
    /// What the last pose solve reported: outlying odometry and anchors.
    pub pose_problems: Vec<String>,
    pub show_problems: bool,
    pub map_runs: map_runs::MapRunsState,
    pub map: DisplayMap,
    /// The mosaic of a build in progress, shown while it grows; dropped if it fails.
    pub building: Option<DisplayMap>,
    pub refine_map: Option<Arc<RefineMap>>,
    pub poses: Option<Arc<ReferencePoses>>,
    /// The level of each pose-graph gallery, from where the solved frames are (see
    /// `timtam_core::survey::gallery_levels`).
    pub gallery_levels: std::collections::BTreeMap<String, Option<String>>,
    /// What `poses` were solved from, and what the running build solves from.
    poses_inputs: Option<PoseInputs>,
    pending_pose_inputs: Option<PoseInputs>,
    pub rssi: Option<RssiReport>,
    pub scan: usize,
    pub level: usize,
    pub view: CanvasView,
    pub layers: LayerSettings,
    pub overlays: Overlays,
    pub tool: Tool,
    /// The reference frame a new anchor is placed for (None: the one nearest the click).
    pub anchor_frame: Option<usize>,
    /// The query frame an initial pose is set for.
    pub initial_pose_frame: Option<usize>,
    pub history: History,
    pub jobs: Jobs,
    pub notifications: Vec<Notification>,
    pub show_messages: bool,
    pub selection: Option<Selection>,
    pub timeline: Timeline,
    pub tab: Tab,
    pub params_editor: ParamsEditor,
    pub filter: ResultsFilter,
    pub current_run: Option<usize>,
    pub inspection: Option<Inspection>,
    pub measure: Option<([f64; 2], [f64; 2])>,
    pub drag: Option<canvas::DragState>,
    /// Set when the view should fit the map once it has tiles.
    pub fit_pending: bool,
    pub inspector_panel: panels::InspectorPanel,
    /// A g2o pose graph imported for display, with its file.
    pub imported_graph: Option<(PathBuf, timtam_core::survey::PoseGraph)>,
    /// When the window opened (to report how soon the map was on screen).
    pub launched: Option<Instant>,
    /// File ▸ Import ROS 2 bag, while its window is open.
    pub import_bag: Option<import_bag::ImportDialog>,
    /// The kind of mask the Mask tool draws.
    pub mask_kind: timtam_core::survey::MaskKind,
    /// The corners of the mask being drawn (world metres).
    pub drawing: Vec<[f64; 2]>,
    /// The reason typed for excluding the selected frame.
    pub exclude_reason: String,
    /// Mosaic builds started (each rebuild, each replay): a replay is one build.
    pub builds_started: usize,
    /// A restored view, put back once the map has its levels.
    pub pending_view: Option<session::SavedView>,
    /// Which file dialog is shown; the system's is tried until it fails to open.
    pub dialog_backend: dialogs::DialogBackend,
    /// The system's file dialog (tests put in their own).
    pub system_dialog: dialogs::SystemDialog,
    /// The studio's own file picker, while open.
    pub file_picker: Option<dialogs::FilePicker>,
    /// The mine grid of the survey's control points and the plan drawn under the map.
    pub mine_plan: mine_plan::MinePlan,
    /// The map shown is the first look at the guessed poses: the registered map that
    /// follows is fitted to the view again.
    refit_after_preview: bool,
    /// The session file as last written, and when.
    saved_session: Option<session::Session>,
    session_saved_at: Option<Instant>,
}

impl Studio {
    /// A studio with nothing open; `studio_dir` holds the recent list and autosave.
    pub fn new(studio_dir: Option<PathBuf>) -> Studio {
        let recent = RecentFiles::load(studio_dir.as_deref());
        let mut studio = Studio {
            project: Project::default(),
            project_path: None,
            autosave_path: None,
            studio_dir,
            recent,
            survey: None,
            survey_problems: Vec::new(),
            pose_problems: Vec::new(),
            show_problems: false,
            map_runs: Default::default(),
            map: DisplayMap::default(),
            building: None,
            refine_map: None,
            poses: None,
            gallery_levels: Default::default(),
            poses_inputs: None,
            pending_pose_inputs: None,
            rssi: None,
            scan: 0,
            level: 0,
            view: CanvasView::default(),
            layers: LayerSettings::default(),
            overlays: Overlays::default(),
            tool: Tool::Select,
            anchor_frame: None,
            initial_pose_frame: None,
            history: History::default(),
            jobs: Jobs::default(),
            notifications: Vec::new(),
            show_messages: false,
            selection: None,
            timeline: Timeline::default(),
            tab: Tab::Layers,
            params_editor: ParamsEditor::default(),
            filter: ResultsFilter::default(),
            current_run: None,
            inspection: None,
            measure: None,
            drag: None,
            fit_pending: true,
            inspector_panel: Default::default(),
            launched: None,
            imported_graph: None,
            import_bag: None,
            mask_kind: timtam_core::survey::MaskKind::NoMap,
            drawing: Vec::new(),
            exclude_reason: String::new(),
            pending_view: None,
            builds_started: 0,
            dialog_backend: dialogs::DialogBackend::from_env(),
            system_dialog: dialogs::rfd_dialog,
            file_picker: None,
            mine_plan: Default::default(),
            refit_after_preview: false,
            saved_session: None,
            session_saved_at: None,
        };
        studio.reset_params_editor();
        studio
    }

    /// Opens a survey folder, a project file or a ROS 2 bag (by what it is).
    pub fn open(&mut self, path: &Path) {
        if path.extension().is_some_and(|e| e == "g2o") {
            self.import_g2o(path);
        } else if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("dxf"))
        {
            self.open_plan(path);
        } else if !path.join("survey.json").exists()
            && (timtam_core::bag::looks_like_bag(path)
                || path.file_name().is_some_and(|n| n == "metadata.yaml"))
        {
            self.start_bag_import(path);
        } else if path.is_dir() {
            self.open_survey(path);
        } else if path.file_name().is_some_and(|n| n == "survey.json")
            && let Some(dir) = path.parent()
        {
            self.open_survey(dir);
        } else {
            self.open_project(path);
        }
    }

    /// Starts loading a survey into a new project.
    pub fn open_survey(&mut self, path: &Path) {
        self.project = Project {
            survey: Some(path.to_path_buf()),
            ..Project::default()
        };
        self.project_path = None;
        self.autosave_path = self.autosave_for(path);
        self.restore_autosave(path);
        self.after_project_change();
        self.recent.push(path);
        self.save_recent();
        self.jobs.load(path.to_path_buf());
    }

    pub fn open_project(&mut self, path: &Path) {
        match Project::load(path) {
            Ok(project) => {
                let survey = project.survey.clone();
                self.project = project;
                self.project_path = Some(path.to_path_buf());
                self.after_project_change();
                self.recent.push(path);
                self.save_recent();
                match survey {
                    Some(s) => self.jobs.load(s),
                    None => self.notify_error("the project names no survey".into()),
                }
            }
            Err(e) => self.notify_error(format!("{e:#}")),
        }
    }

    fn after_project_change(&mut self) {
        self.history.clear();
        self.survey = None;
        self.survey_problems.clear();
        self.pose_problems.clear();
        self.map = DisplayMap::default();
        self.building = None;
        self.refine_map = None;
        self.poses = None;
        self.gallery_levels.clear();
        self.poses_inputs = None;
        self.rssi = None;
        self.selection = None;
        self.inspection = None;
        self.current_run = if self.project.runs.is_empty() {
            None
        } else {
            Some(self.project.runs.len() - 1)
        };
        self.fit_pending = true;
        self.reset_params_editor();
    }

    fn save_recent(&mut self) {
        if let Some(dir) = &self.studio_dir
            && let Err(e) = self.recent.save(dir)
        {
            self.notify_error(format!("saving the recent-files list: {e:#}"));
        }
    }

    pub fn notify(&mut self, text: String) {
        self.notifications.push(Notification {
            error: false,
            text,
            at: Instant::now(),
        });
    }

    pub fn notify_error(&mut self, text: String) {
        self.notifications.push(Notification {
            error: true,
            text,
            at: Instant::now(),
        });
    }

    /// Saves the project to its file (or `path`), atomically.
    pub fn save_project(&mut self, path: Option<PathBuf>) {
        let Some(path) = path.or_else(|| self.project_path.clone()) else {
            self.notify_error("choose where to save the project first (Save as…)".into());
            return;
        };
        match self.project.save(&path) {
            Ok(()) => {
                self.notify(format!("saved {}", path.display()));
                self.project_path = Some(path.clone());
                self.recent.push(&path);
                self.save_recent();
            }
            Err(e) => self.notify_error(format!("{e:#}")),
        }
    }

    /// After each edit: the project goes to its file, or to the autosave file.
    fn autosave(&mut self) {
        let Some(path) = self
            .project_path
            .clone()
            .or_else(|| self.autosave_path.clone())
        else {
            return;
        };
        if let Err(e) = self.project.save(&path) {
            self.notify_error(format!("autosave: {e:#}"));
        }
    }

    /// Applies an edit to the editable state, records it for undo, autosaves and
    /// starts what it calls for.
    pub fn edit(&mut self, kind: EditKind, label: &str, change: impl FnOnce(&mut Editable)) {
        let before = self.project.editable.clone();
        change(&mut self.project.editable);
        self.history
            .record(kind, label, before.clone(), &self.project.editable);
        if before != self.project.editable {
            self.after_edit(kind, &before);
        }
    }

    fn after_edit(&mut self, kind: EditKind, before: &Editable) {
        self.autosave();
        match kind {
            EditKind::Anchors
            | EditKind::Edges
            | EditKind::Curation
            | EditKind::Markers
            | EditKind::MapRuns => self.start_build(None),
            EditKind::Params => {
                self.reset_params_editor();
                if before.params.mosaic != self.project.editable.params.mosaic {
                    self.start_build(None);
                }
                if before.params.wifi != self.project.editable.params.wifi {
                    self.start_rssi();
                }
            }
            EditKind::InitialPoses | EditKind::Verdicts => {}
        }
    }

    pub fn undo(&mut self) {
        let before = self.project.editable.clone();
        if let Some((kind, label)) = self.history.undo(&mut self.project.editable) {
            self.notify(format!("undid: {label}"));
            self.after_edit(kind, &before);
        }
    }

    pub fn redo(&mut self) {
        let before = self.project.editable.clone();
        if let Some((kind, label)) = self.history.redo(&mut self.project.editable) {
            self.notify(format!("redid: {label}"));
            self.after_edit(kind, &before);
        }
    }

    /// Rebuilds the mosaic in the background (to frame `stop_at` for the timeline).
    pub fn start_build(&mut self, stop_at: Option<usize>) {
        self.timeline.pace = None;
        self.start_build_paced(stop_at, None);
    }

    fn start_build_paced(
        &mut self,
        stop_at: Option<usize>,
        pace: Option<Arc<std::sync::atomic::AtomicUsize>>,
    ) {
        self.builds_started += 1;
        if self.start_runs_build() {
            return;
        }
        let Some(survey) = self.curated_survey() else {
            return;
        };
        let e = &self.project.editable;
        let inputs = PoseInputs {
            anchors: e.anchors.clone(),
            exclusions: survey.exclusions.clone(),
            masks: survey.masks.clone(),
            reviews: e.edge_reviews.clone(),
            rejected_markers: e.rejected_markers.clone(),
            register: e.params.register.clone(),
            resolution_m: e.params.mosaic.resolution_m,
        };
        let source = match (&self.poses, &self.poses_inputs) {
            (Some(poses), Some(solved)) if *solved == inputs => {
                jobs::PoseSource::Solved(poses.clone())
            }
            _ => jobs::PoseSource::Solve {
                anchors: e.anchors.clone(),
                reviews: e.reviews(),
                rejected_markers: e.rejected_markers.clone(),
            },
        };
        self.pending_pose_inputs = Some(inputs);
        self.jobs
            .build(survey, source, e.params.clone(), stop_at, pace);
    }

    pub fn start_rssi(&mut self) {
        if let Some(survey) = &self.survey
            && survey.graph.is_some()
        {
            self.jobs
                .rssi(survey.clone(), self.project.editable.params.clone());
        }
    }

    pub fn start_refine(&mut self) {
        match (self.curated_survey(), &self.refine_map) {
            (Some(survey), Some(map)) => self.jobs.refine(
                survey,
                map.clone(),
                self.project.editable.params.clone(),
                self.project
                    .editable
                    .initial_poses
                    .iter()
                    .map(|(id, p)| (id.clone(), timtam_core::Pose2::new(p[0], p[1], p[2])))
                    .collect(),
            ),
            _ => self.notify_error("build the mosaic before refining".into()),
        }
    }

    /// Calibrates the map's gate on its own ceiling, in the background.
    pub fn start_calibrate(&mut self) {
        match (self.curated_survey(), &self.poses, &self.refine_map) {
            (Some(survey), Some(poses), Some(_)) => {
                self.jobs
                    .calibrate(survey, poses.clone(), self.project.editable.params.clone())
            }
            _ => self.notify_error("build the mosaic before calibrating its gate".into()),
        }
    }

    /// `map` with the project's gate where it holds for the parameters (the map's
    /// refinements then use it), else the shipped model.
    fn with_project_gate(&self, map: Arc<RefineMap>) -> Arc<RefineMap> {
        let gate =
            self.project.gate.clone().filter(|g| {
                timtam_core::gate::check(&self.project.editable.params, Some(g)).is_ok()
            });
        if map.gate == gate {
            return map;
        }
        let map = Arc::try_unwrap(map).unwrap_or_else(|shared| (*shared).clone());
        Arc::new(map.with_gate(gate))
    }

    pub fn start_inspect(&mut self, run: usize, index: usize) {
        let (Some(survey), Some(map)) = (&self.survey, &self.refine_map) else {
            return;
        };
        let Some(r) = self.project.runs.get(run) else {
            return;
        };
        let Some(result) = r.results.get(index) else {
            return;
        };
        self.jobs.inspect(
            survey.clone(),
            map.clone(),
            r.params.clone(),
            run,
            result.clone(),
        );
    }

    /// Applies what the jobs reported since the last frame. Never waits.
    pub fn poll_jobs(&mut self) {
        for (kind, msg) in self.jobs.poll() {
            match msg {
                JobMsg::Loaded(result) => match *result {
                    Ok(survey) => self.survey_loaded(survey),
                    Err(e) => {
                        self.survey_problems = vec![e.clone()];
                        self.show_problems = true;
                        self.notify_error(format!("the survey did not open: {e}"));
                    }
                },
                JobMsg::BuildStarted {
                    poses,
                    levels,
                    tile_px,
                    resolution_m,
                    total,
                } => {
                    self.take_pose_problems(&poses);
                    if let Some(survey) = &self.survey {
                        self.gallery_levels =
                            timtam_core::survey::gallery_levels(survey, &poses.world_from_vehicle);
                    }
                    self.poses = Some(poses);
                    self.poses_inputs = self.pending_pose_inputs.clone();
                    self.building = Some(DisplayMap::new(&levels, tile_px, resolution_m, total));
                }
                JobMsg::Tiles { tiles, frames_done } => {
                    if let Some(b) = &mut self.building {
                        b.apply(tiles, frames_done);
                    }
                }
                JobMsg::Built {
                    map,
                    frames_done,
                    skipped,
                    preview,
                } => {
                    if let Some(mut b) = self.building.take() {
                        b.frames_done = frames_done;
                        // The back's relief each level's mosaic was projected onto.
                        for level in b.levels.iter_mut() {
                            level.relief = map
                                .levels
                                .iter()
                                .find(|l| l.level == level.level)
                                .and_then(|l| l.relief.clone());
                        }
                        if self.map.levels.is_empty() || self.refit_after_preview {
                            let w = b.max_weight().max(1);
                            self.layers.weight_range = (0.0, w as f32);
                            // The first finished mosaic of a survey is shown whole (and
                            // again once registered, after its first look).
                            self.fit_pending = true;
                            self.refit_after_preview = preview;
                        }
                        self.map = b;
                    }
                    if frames_done == self.map.frames_total {
                        self.refine_map = Some(self.with_project_gate(map));
                    }
                    for s in skipped {
                        self.notify_error(format!("skipped frame {}: {}", s.frame_id, s.reason));
                    }
                }
                JobMsg::RunSurveys(read) => self.run_surveys_read(read),
                JobMsg::RunsBuilt(b) => self.runs_built(b.0, b.1),
                JobMsg::Refined(outcome) => {
                    let jobs::RefineOutcome {
                        results,
                        skipped,
                        params,
                    } = *outcome;
                    let n = self.project.runs.len() + 1;
                    let applied = results.iter().filter(|r| r.applied).count();
                    self.notify(format!(
                        "run {n}: {} queries refined, {applied} applied, {} skipped",
                        results.len(),
                        skipped.len()
                    ));
                    self.project.runs.push(Run {
                        name: format!("Run {n}"),
                        params,
                        results,
                        skipped,
                        verdicts: Default::default(),
                    });
                    self.current_run = Some(self.project.runs.len() - 1);
                    self.tab = Tab::Runs;
                    self.autosave();
                }
                JobMsg::Rssi(result) => match *result {
                    Ok(report) => {
                        self.scan = self.scan.min(report.scans.len().saturating_sub(1));
                        for w in &report.warnings {
                            self.survey_problems.push(format!("Wi-Fi: {w}"));
                        }
                        self.rssi = Some(report);
                    }
                    Err(e) => self.notify_error(format!("Wi-Fi: {e}")),
                },
                JobMsg::Calibrated(result) => match *result {
                    Ok(gate) => {
                        self.notify(format!(
                            "gate calibrated on {} held-out frames: {}",
                            gate.held_out_frames,
                            gate.source_text()
                        ));
                        self.project.gate = Some(gate);
                        if let Some(map) = self.refine_map.take() {
                            self.refine_map = Some(self.with_project_gate(map));
                        }
                        self.autosave();
                    }
                    Err(e) => self.notify_error(format!("calibrating the gate: {e}")),
                },
                JobMsg::Inspected(result) => match *result {
                    Ok(i) => {
                        self.inspector_panel.clear();
                        self.inspection = Some(i);
                    }
                    Err(e) => self.notify_error(format!("inspecting: {e}")),
                },
                JobMsg::Exported(result) => match result {
                    Ok(done) => {
                        for l in done.left_out {
                            self.notify_error(format!("left out of the export: {l}"));
                        }
                        self.notify(format!("exported the map to {}", done.to.display()));
                    }
                    Err(e) => self.notify_error(format!("export failed (nothing replaced): {e}")),
                },
                JobMsg::BagListed(result) => self.bag_listed(*result),
                JobMsg::BagImported(result) => self.bag_imported(*result),
                JobMsg::Failed(e) => {
                    if kind == JobKind::Build {
                        self.building = None;
                    }
                    self.notify_error(format!(
                        "{}: {e} (the previous result is kept)",
                        kind.label()
                    ));
                }
                JobMsg::Cancelled => {
                    if kind == JobKind::Build {
                        self.building = None;
                    }
                    self.notify(format!(
                        "{} cancelled; the previous result is kept",
                        kind.label()
                    ));
                }
            }
        }
    }

    /// The survey's problems and the last pose solve's, as the status bar counts them.
    pub fn problem_count(&self) -> usize {
        self.survey_problems.len() + self.pose_problems.len()
    }

    fn survey_loaded(&mut self, survey: Survey) {
        self.pose_problems.clear();
        self.survey_problems = survey.warnings.iter().map(|w| w.to_string()).collect();
        for s in &survey.skipped {
            self.survey_problems
                .push(format!("skipped frame {}: {}", s.frame_id, s.reason));
        }
        self.show_problems = !self.survey_problems.is_empty();
        if self.project.editable.anchors.is_empty() {
            self.project.editable.anchors = survey.all_anchors();
        }
        let e = &mut self.project.editable;
        e.exclusions
            .get_or_insert_with(|| survey.exclusions.clone());
        e.masks.get_or_insert_with(|| survey.masks.clone());
        // The first query frame on the level the map opens on.
        let first_level = survey.levels().into_iter().next().flatten();
        let is_query = |f: &&timtam_core::survey::Frame| f.role == timtam_core::Role::Query;
        self.initial_pose_frame = survey
            .frames
            .iter()
            .position(|f| is_query(&f) && f.level == first_level)
            .or_else(|| survey.frames.iter().position(|f| is_query(&f)));
        let name = survey.manifest.name.clone();
        self.mine_plan.survey_opened(
            &survey,
            self.project.editable.params.grid.model,
            self.project.plan.as_deref(),
        );
        if let Some(e) = self.mine_plan.grid_error.clone() {
            self.survey_problems.push(e);
            self.show_problems = true;
        }
        self.survey = Some(Arc::new(survey));
        self.notify(format!("opened survey “{name}”"));
        self.start_build(None);
        self.start_rssi();
    }

    /// One frame: drain jobs, then paint everything.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        if let Ok(mut w) = self.jobs.waker.lock()
            && w.is_none()
        {
            let c = ctx.clone();
            *w = Some(Box::new(move || c.request_repaint()));
        }
        self.poll_jobs();
        self.poll_plan(&ctx);
        self.handle_dropped_files(&ctx);
        self.handle_shortcuts(&ctx);
        self.advance_timeline();
        panels::top_bar_ui(self, ui);
        panels::status_bar_ui(self, ui);
        panels::side_panel_ui(self, ui);
        panels::timeline_ui(self, ui);
        egui::CentralPanel::no_frame().show(ui, |ui| {
            canvas::canvas_ui(self, ui);
        });
        if let Some(t) = self.launched
            && self.shown_map().levels.iter().any(|l| !l.tiles.is_empty())
        {
            eprintln!(
                "timtam studio: the map is on screen {:.2} s after launch",
                t.elapsed().as_secs_f64()
            );
            self.launched = None;
        }
        self.apply_pending_view();
        if !self.fit_pending {
            self.save_session(true);
        }
        panels::problems_window_ui(self, &ctx);
        panels::messages_window_ui(self, &ctx);
        panels::map_runs_window_ui(self, &ctx);
        dialogs::file_picker_ui(self, &ctx);
        panels::inspector_window_ui(self, &ctx);
        panels::import_bag_window_ui(self, &ctx);
        panels::toasts_ui(self, &ctx);
        if self.jobs.any_running() || self.timeline.playing {
            ctx.request_repaint_after(std::time::Duration::from_millis(50));
        }
    }

    fn handle_dropped_files(&mut self, ctx: &egui::Context) {
        let dropped: Vec<PathBuf> = ctx.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        });
        match dropped.first() {
            // With the runs window open, a survey dropped is a later run of the map.
            Some(path) if self.map_runs.show && path.join("survey.json").is_file() => {
                self.add_map_run(path)
            }
            Some(path) => self.open(path),
            None => {}
        }
    }

    fn handle_shortcuts(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let (undo, redo, delete, fit) = ctx.input_mut(|i| {
            let redo = i.consume_key(
                egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
                egui::Key::Z,
            );
            let undo = i.consume_key(egui::Modifiers::COMMAND, egui::Key::Z);
            let delete = i.consume_key(egui::Modifiers::NONE, egui::Key::Delete);
            let fit = i.consume_key(egui::Modifiers::NONE, egui::Key::F);
            (undo, redo, delete, fit)
        });
        if redo {
            self.redo();
        } else if undo {
            self.undo();
        }
        if delete && let Some(Selection::Anchor(i)) = self.selection.clone() {
            self.delete_anchor(i);
        }
        if fit {
            self.fit_pending = true;
        }
    }

    pub fn delete_anchor(&mut self, index: usize) {
        if index < self.project.editable.anchors.len() {
            self.edit(EditKind::Anchors, "Delete anchor", |e| {
                e.anchors.remove(index);
            });
            self.selection = None;
        }
    }

    /// The display map the canvas draws: the growing one while a build runs.
    pub fn shown_map(&mut self) -> &mut DisplayMap {
        if self.building_shown()
            && let Some(b) = &mut self.building
        {
            return b;
        }
        &mut self.map
    }

    /// Whether the canvas shows the build in progress: once it has levels, and, where a
    /// map is already shown (the first look before the registrations), once it has
    /// tiles, so that a rebuild never blanks the canvas.
    pub fn building_shown(&self) -> bool {
        self.building.as_ref().is_some_and(|b| {
            !b.levels.is_empty()
                && (self.map.levels.is_empty() || b.levels.iter().any(|l| !l.tiles.is_empty()))
        })
    }
}

/// The eframe application around a [`Studio`].
pub struct StudioApp {
    pub studio: Studio,
}

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.studio.ui(ui);
    }

    fn on_exit(&mut self) {
        self.studio.save_session(false);
    }
}

/// Opens the studio window on `path` (a survey folder or project file); with none,
/// on what was open last (else `fallback`).
pub fn run(path: Option<PathBuf>, fallback: PathBuf) -> anyhow::Result<()> {
    let mut studio = Studio::new(project::studio_dir());
    studio.launched = Some(Instant::now());
    match path {
        Some(path) => studio.open(&path),
        None => {
            if !studio.restore_last_session() {
                studio.open(&fallback);
            }
        }
    }
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("timtam studio")
            .with_inner_size([1400.0, 860.0])
            .with_drag_and_drop(true),
        ..Default::default()
    };
    eframe::run_native(
        "timtam studio",
        options,
        Box::new(|_cc| Ok(Box::new(StudioApp { studio }))),
    )
    .map_err(|e| anyhow::anyhow!("the studio window: {e}"))
}
