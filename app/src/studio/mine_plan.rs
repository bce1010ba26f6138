//! The mine plan and grid in the studio: the survey's `control.csv` fitted to the grid
//! when the survey opens, a plan drawing (the survey's `plan.dxf`, File ▸ Open plan…,
//! or a DXF dropped on the window) read on a background thread, its lines taken into
//! the survey's frame for the canvas, and the reference poses checked against its
//! centrelines whenever they change. The canvas draws it in `canvas::plan`, the
//! Layers tab lists it in `panels::plan`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, channel};
use timtam_core::Survey;
use timtam_core::anchors::ReferencePoses;
use timtam_core::plan::{GridFit, LayerKind, Plan, PlanCheck};

/// One plan line in the survey's frame, with its box for culling.
pub struct ShownLine {
    pub kind: LayerKind,
    /// `None`: on every level.
    pub level: Option<String>,
    pub points_in_world: Vec<[f64; 2]>,
    /// `[x_min, y_min, x_max, y_max]`.
    pub bounds: [f64; 4],
}

/// How the plan is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanStyle {
    pub visible: bool,
    pub opacity: f32,
}

impl Default for PlanStyle {
    fn default() -> Self {
        PlanStyle {
            visible: true,
            opacity: 0.8,
        }
    }
}

/// The studio's plan and grid.
#[derive(Default)]
pub struct MinePlan {
    /// The survey's `control.csv` fitted (none without control points).
    pub grid: Option<GridFit>,
    /// Why the control points gave no grid.
    pub grid_error: Option<String>,
    pub plan: Option<Arc<Plan>>,
    /// The file being read, and where its result arrives.
    loading: Option<(PathBuf, Receiver<Result<Plan, String>>)>,
    pub lines: Vec<ShownLine>,
    pub style: PlanStyle,
    /// The reference poses against the centrelines, and the poses it was made for.
    pub check: Option<PlanCheck>,
    checked_poses: Option<Arc<ReferencePoses>>,
}

impl MinePlan {
    /// The grid of a survey just opened, and its plan: `plan` where given (the
    /// project's), else the survey's `plan.dxf` if it has one.
    pub fn survey_opened(
        &mut self,
        survey: &Survey,
        model: timtam_core::params::GridModel,
        plan: Option<&Path>,
    ) {
        *self = MinePlan {
            style: self.style,
            ..Default::default()
        };
        match timtam_core::plan::grid::survey_grid(survey, model) {
            Ok(grid) => self.grid = grid,
            Err(e) => self.grid_error = Some(e.to_string()),
        }
        let own = survey.root.join("plan.dxf");
        match plan {
            Some(p) => self.start_loading(p),
            None if own.is_file() => self.start_loading(&own),
            None => {}
        }
    }

    /// Starts reading a plan drawing; it replaces the current one when read.
    pub fn start_loading(&mut self, path: &Path) {
        let (tx, rx) = channel();
        let file = path.to_path_buf();
        std::thread::spawn(move || {
            // The studio may have closed; nothing is left to tell.
            let _ = tx.send(Plan::load(&file).map_err(|e| e.to_string()));
        });
        self.loading = Some((path.to_path_buf(), rx));
    }

    /// The file being read, if one is.
    pub fn loading(&self) -> Option<&Path> {
        self.loading.as_ref().map(|(p, _)| p.as_path())
    }

    /// Takes a plan read in the background (its message for the user: what was read, or
    /// why not), and checks the poses again where they or the plan changed.
    pub fn poll(
        &mut self,
        survey: Option<&Survey>,
        poses: Option<&Arc<ReferencePoses>>,
    ) -> Option<Result<String, String>> {
        let mut said = None;
        if let Some((path, rx)) = &self.loading
            && let Ok(result) = rx.try_recv()
        {
            let path = path.clone();
            self.loading = None;
            said = Some(match result {
                Ok(plan) => {
                    let text = format!(
                        "plan {}: {} lines on {} layers{}",
                        path.display(),
                        plan.lines.len(),
                        plan.layers.len(),
                        plan.report
                            .warnings
                            .first()
                            .map(|w| format!(" ({w})"))
                            .unwrap_or_default()
                    );
                    self.set_plan(plan);
                    Ok(text)
                }
                Err(e) => Err(e),
            });
        }
        if let (Some(plan), Some(survey), Some(poses)) = (&self.plan, survey, poses)
            && !self
                .checked_poses
                .as_ref()
                .is_some_and(|c| Arc::ptr_eq(c, poses))
        {
            self.check = Some(timtam_core::pipeline::plan::check_survey_against_plan(
                survey,
                &poses.world_from_vehicle,
                plan,
                self.grid.as_ref(),
            ));
            self.checked_poses = Some(Arc::clone(poses));
        }
        said
    }

    /// Puts a plan in place: its lines into the survey's frame through the grid.
    pub fn set_plan(&mut self, plan: Plan) {
        let grid = self
            .grid
            .as_ref()
            .map_or(timtam_core::plan::GridTransform::IDENTITY, |g| g.transform);
        self.lines = plan
            .lines
            .iter()
            .filter_map(|line| {
                let layer = plan.layers.get(line.layer)?;
                let points_in_world: Vec<[f64; 2]> = line
                    .points_in_grid
                    .iter()
                    .map(|p| grid.survey_from_grid(*p))
                    .collect();
                let mut bounds = [
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ];
                for p in &points_in_world {
                    bounds = [
                        bounds[0].min(p[0]),
                        bounds[1].min(p[1]),
                        bounds[2].max(p[0]),
                        bounds[3].max(p[1]),
                    ];
                }
                Some(ShownLine {
                    kind: layer.kind,
                    level: layer.level.clone(),
                    points_in_world,
                    bounds,
                })
            })
            .collect();
        self.plan = Some(Arc::new(plan));
        self.check = None;
        self.checked_poses = None;
    }

    /// A survey-frame point in the grid, where there is one.
    pub fn in_grid(&self, point_in_world: [f64; 2]) -> Option<[f64; 2]> {
        self.grid
            .as_ref()
            .map(|g| g.transform.grid_from_survey(point_in_world))
    }
}

impl super::Studio {
    /// Reads a plan drawing to draw under the map (the project remembers it).
    pub fn open_plan(&mut self, path: &Path) {
        self.project.plan = Some(path.to_path_buf());
        self.mine_plan.start_loading(path);
        self.mine_plan.style.visible = true;
    }

    /// Takes a plan read in the background and keeps the check of the poses current.
    pub(super) fn poll_plan(&mut self, ctx: &egui::Context) {
        let said = self
            .mine_plan
            .poll(self.survey.as_deref(), self.poses.as_ref());
        match said {
            Some(Ok(text)) => self.notify(text),
            Some(Err(e)) => self.notify_error(format!("the plan: {e}")),
            None => {}
        }
        if self.mine_plan.loading().is_some() {
            ctx.request_repaint_after(std::time::Duration::from_millis(50));
        }
    }
}
