//! File dialogs that always work. The system's dialog (rfd, through the XDG desktop
//! portal) is tried first; where it cannot open (no portal runs: a plain X session,
//! many field laptops) the failure is said in Messages and as a toast, and the
//! studio's own file picker takes over for the rest of the session.

use super::Studio;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What a chosen path is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    OpenSurvey,
    OpenProject,
    SaveProjectAs,
    ExportLayers,
    ExportRerun,
    ExportGeojson,
    ExportG2o,
    ImportBag,
    ImportG2o,
    /// The survey folder a bag import writes.
    BagOutput,
    /// A later run of the map's mine.
    AddRun,
    /// The mine plan (DXF).
    OpenPlan,
}

/// What kind of path is asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    Folder,
    File,
    /// A file to write, with a suggested name.
    Save(&'static str),
}

/// One question for a file dialog.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Request {
    pub purpose: Purpose,
    pub title: &'static str,
    pub pick: Pick,
    /// A filter's name and the file extensions it shows.
    pub filter: Option<(&'static str, &'static [&'static str])>,
}

impl Purpose {
    pub fn request(self) -> Request {
        let (title, pick, filter): (_, _, Option<(&str, &[&str])>) = match self {
            Purpose::OpenSurvey => ("Open a survey folder", Pick::Folder, None),
            Purpose::OpenProject => (
                "Open a project",
                Pick::File,
                Some(("timtam project", &["json"])),
            ),
            Purpose::SaveProjectAs => (
                "Save the project as",
                Pick::Save("project.timtam.json"),
                Some(("timtam project", &["json"])),
            ),
            Purpose::ExportLayers => ("Export the map folder", Pick::Folder, None),
            Purpose::ExportRerun => (
                "Export a Rerun recording",
                Pick::Save("survey.rrd"),
                Some(("Rerun recording", &["rrd"])),
            ),
            Purpose::ExportGeojson => ("Export GeoJSON layers into", Pick::Folder, None),
            Purpose::ExportG2o => ("Export g2o into", Pick::Folder, None),
            Purpose::ImportBag => (
                "A ROS 2 bag",
                Pick::File,
                Some(("ROS 2 bag", &["mcap", "db3", "yaml"])),
            ),
            Purpose::ImportG2o => (
                "Import a g2o graph",
                Pick::File,
                Some(("g2o", &["g2o", "txt"])),
            ),
            Purpose::BagOutput => ("The survey folder to write", Pick::Folder, None),
            Purpose::AddRun => ("Add a later run (a survey folder)", Pick::Folder, None),
            Purpose::OpenPlan => (
                "Open the mine plan",
                Pick::File,
                Some(("DXF drawing", &["dxf"])),
            ),
        };
        Request {
            purpose: self,
            title,
            pick,
            filter,
        }
    }
}

/// Which dialog the studio shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DialogBackend {
    /// The system's, through rfd.
    #[default]
    System,
    /// The studio's own picker (also forced with `TIMTAM_FILE_DIALOG=builtin`).
    Builtin,
}

impl DialogBackend {
    pub fn from_env() -> DialogBackend {
        match std::env::var("TIMTAM_FILE_DIALOG").as_deref() {
            Ok("builtin") => DialogBackend::Builtin,
            _ => DialogBackend::System,
        }
    }
}

/// A system dialog: the path chosen, or `None` (cancelled, or it could not open).
pub type SystemDialog = fn(&Request) -> Option<PathBuf>;

/// The system dialog through rfd.
pub fn rfd_dialog(request: &Request) -> Option<PathBuf> {
    let mut dialog = rfd::FileDialog::new().set_title(request.title);
    if let Some((name, extensions)) = request.filter {
        dialog = dialog.add_filter(name, extensions);
    }
    match request.pick {
        Pick::Folder => dialog.pick_folder(),
        Pick::File => dialog.pick_file(),
        Pick::Save(name) => dialog.set_file_name(name).save_file(),
    }
}

/// A system dialog that answers sooner than this did not open: nobody cancels one
/// that fast.
const NOT_OPENED_WITHIN: Duration = Duration::from_millis(400);

/// The studio's own file picker, while it is open.
#[derive(Clone, Debug, PartialEq)]
pub struct FilePicker {
    pub request: Request,
    /// The folder listed.
    pub dir: PathBuf,
    /// The folder as typed in the path field.
    pub dir_text: String,
    /// The file chosen or typed (files and saves).
    pub name: String,
    /// The folder's sub-folders and the files the filter shows, sorted, folders first.
    pub entries: Vec<(String, bool)>,
    /// Why the folder cannot be listed, or the choice is refused.
    pub error: Option<String>,
}

impl FilePicker {
    pub fn new(request: Request, dir: PathBuf) -> FilePicker {
        let name = match request.pick {
            Pick::Save(name) => name.to_string(),
            _ => String::new(),
        };
        let mut picker = FilePicker {
            request,
            dir: PathBuf::new(),
            dir_text: String::new(),
            name,
            entries: Vec::new(),
            error: None,
        };
        picker.enter(dir);
        picker
    }

    /// Lists `dir` (staying where it was, with the reason, if it cannot be read).
    pub fn enter(&mut self, dir: PathBuf) {
        let dir = dir.canonicalize().unwrap_or(dir);
        match list(&dir, self.request.filter.map(|f| f.1)) {
            Ok(entries) => {
                self.dir_text = dir.display().to_string();
                self.dir = dir;
                self.entries = entries;
                self.error = None;
            }
            Err(e) => self.error = Some(format!("{}: {e}", dir.display())),
        }
    }

    /// The path chosen now, or why there is none.
    pub fn choice(&self) -> Result<PathBuf, String> {
        match self.request.pick {
            Pick::Folder => Ok(self.dir.clone()),
            Pick::File => {
                let path = self.dir.join(&self.name);
                if self.name.is_empty() || !path.is_file() {
                    Err("choose a file".into())
                } else {
                    Ok(path)
                }
            }
            Pick::Save(_) => {
                if self.name.trim().is_empty() || self.name.contains('/') {
                    Err("type a file name".into())
                } else {
                    Ok(self.dir.join(self.name.trim()))
                }
            }
        }
    }
}

fn list(dir: &Path, extensions: Option<&[&str]>) -> std::io::Result<Vec<(String, bool)>> {
    let mut entries = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let is_dir = entry.path().is_dir();
        let shown = is_dir
            || extensions.is_none_or(|ext| {
                Path::new(&name)
                    .extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| ext.iter().any(|x| x.eq_ignore_ascii_case(e)))
            });
        if shown {
            entries.push((name, is_dir));
        }
    }
    entries.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    Ok(entries)
}

impl Studio {
    /// Asks for a path for `purpose`, in the system's dialog or the studio's own.
    pub fn choose_path(&mut self, purpose: Purpose) {
        let request = purpose.request();
        if self.dialog_backend == DialogBackend::System {
            let start = Instant::now();
            match (self.system_dialog)(&request) {
                Some(path) => return self.path_chosen(purpose, path),
                None if start.elapsed() >= NOT_OPENED_WITHIN => return, // cancelled
                None => {
                    self.notify_error(
                        "the system file dialog did not open (no xdg-desktop-portal running?): \
                         the studio's own file picker is used instead"
                            .into(),
                    );
                    self.dialog_backend = DialogBackend::Builtin;
                }
            }
        }
        let dir = self.picker_start_dir();
        self.file_picker = Some(FilePicker::new(request, dir));
    }

    /// Where the studio's picker opens: by the open survey, else here, else home.
    fn picker_start_dir(&self) -> PathBuf {
        self.project
            .survey
            .as_deref()
            .and_then(Path::parent)
            .filter(|p| p.is_dir())
            .map(Path::to_path_buf)
            .or_else(|| std::env::current_dir().ok())
            .or_else(|| std::env::var_os("HOME").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from("/"))
    }

    /// Does what `purpose` asked for with the chosen `path`.
    pub fn path_chosen(&mut self, purpose: Purpose, path: PathBuf) {
        match purpose {
            Purpose::OpenSurvey => self.open_survey(&path),
            Purpose::OpenProject => self.open_project(&path),
            Purpose::SaveProjectAs => self.save_project(Some(path)),
            Purpose::ExportLayers => {
                if let Some(survey) = self.curated_survey() {
                    let e = &self.project.editable;
                    self.jobs
                        .export(survey, e.params.clone(), e.anchors.clone(), path);
                }
            }
            Purpose::ExportRerun => {
                if let Some(survey) = self.curated_survey() {
                    let e = &self.project.editable;
                    self.jobs
                        .export_rrd(survey, e.params.clone(), e.anchors.clone(), Some(path));
                }
            }
            Purpose::ExportGeojson => self.export_geojson(&path),
            Purpose::ExportG2o => self.export_g2o(&path),
            Purpose::ImportBag => self.start_bag_import(&path),
            Purpose::ImportG2o => self.import_g2o(&path),
            Purpose::AddRun => self.add_map_run(&path),
            Purpose::OpenPlan => self.open_plan(&path),
            Purpose::BagOutput => {
                if let Some(dialog) = &mut self.import_bag {
                    dialog.out = path.display().to_string();
                }
            }
        }
    }
}

/// The studio's own file picker window, while one is open.
pub fn file_picker_ui(studio: &mut Studio, ctx: &egui::Context) {
    let Some(picker) = &mut studio.file_picker else {
        return;
    };
    let mut open = true;
    let mut enter: Option<PathBuf> = None;
    let mut done: Option<Result<PathBuf, String>> = None;
    egui::Window::new(picker.request.title)
        .id(egui::Id::unique("file_picker"))
        .open(&mut open)
        .collapsible(false)
        .pivot(egui::Align2::CENTER_CENTER)
        .default_pos(ctx.content_rect().center())
        .default_size([520.0, 420.0])
        .show(ctx, |ui| {
            ui.horizontal(|ui| {
                if ui.button("Up").clicked()
                    && let Some(parent) = picker.dir.parent()
                {
                    enter = Some(parent.to_path_buf());
                }
                let field = ui.add(
                    egui::TextEdit::singleline(&mut picker.dir_text)
                        .desired_width(f32::INFINITY)
                        .hint_text("a folder"),
                );
                if field.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter)) {
                    enter = Some(PathBuf::from(picker.dir_text.trim()));
                }
            });
            ui.separator();
            egui::ScrollArea::vertical()
                .max_height(260.0)
                .auto_shrink([false, false])
                .show(ui, |ui| {
                    if picker.entries.is_empty() {
                        ui.weak("(empty)");
                    }
                    for (name, is_dir) in &picker.entries {
                        let label = if *is_dir {
                            format!("{name}/")
                        } else {
                            name.clone()
                        };
                        let selected = !*is_dir && picker.name == *name;
                        let response = ui.selectable_label(selected, label);
                        if response.clicked() {
                            if *is_dir {
                                enter = Some(picker.dir.join(name));
                            } else {
                                picker.name = name.clone();
                            }
                        }
                        if response.double_clicked() && !*is_dir {
                            done = Some(picker.choice());
                        }
                    }
                });
            ui.separator();
            if !matches!(picker.request.pick, Pick::Folder) {
                ui.horizontal(|ui| {
                    let label = ui.label("File name");
                    ui.text_edit_singleline(&mut picker.name)
                        .labelled_by(label.id);
                });
            }
            if let Some(error) = &picker.error {
                ui.colored_label(ui.visuals().error_fg_color, error);
            }
            ui.horizontal(|ui| {
                let action = match picker.request.pick {
                    Pick::Folder => "Choose this folder",
                    Pick::File => "Open",
                    Pick::Save(_) => "Save",
                };
                if ui.button(action).clicked() {
                    done = Some(picker.choice());
                }
                if ui.button("Cancel").clicked() {
                    done = Some(Err(String::new()));
                }
            });
        });
    if let Some(dir) = enter {
        picker.enter(dir);
    }
    match done {
        Some(Ok(path)) => {
            let purpose = picker.request.purpose;
            studio.file_picker = None;
            studio.path_chosen(purpose, path);
        }
        Some(Err(reason)) if reason.is_empty() => studio.file_picker = None,
        Some(Err(reason)) => picker.error = Some(reason),
        None if !open => studio.file_picker = None,
        None => {}
    }
}
