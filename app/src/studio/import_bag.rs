//! File ▸ Import ROS 2 bag: the dialog's state (the bag, its topics, the chosen topics
//! and settings, the import's report) as plain data, and what the studio does when
//! the listing and the import jobs report back. The window is drawn by
//! `panels::import_bag_window_ui`.

use super::Studio;
use super::jobs::{BagListing, JobKind};
use std::path::{Path, PathBuf};
use timtam_core::bag::import::{CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, ODOMETRY, pick_topic};
use timtam_core::bag::{ImportOptions, ImportReport, Topic};

/// Where the dialog is.
pub enum Listing {
    Pending,
    Listed(BagListing),
    Failed(String),
}

/// The import dialog's state.
pub struct ImportDialog {
    pub bag: PathBuf,
    pub listing: Listing,
    pub options: ImportOptions,
    /// The keyframe turn, in degrees as the dialog shows it.
    pub keyframe_deg: f64,
    /// The survey folder to write.
    pub out: String,
    pub report: Option<ImportReport>,
    pub error: Option<String>,
}

impl ImportDialog {
    pub fn new(bag: &Path) -> ImportDialog {
        let options = ImportOptions::default();
        let stem = bag
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "bag".into());
        let out = bag
            .parent()
            .unwrap_or(Path::new("."))
            .join(format!("{stem}-survey"));
        ImportDialog {
            bag: bag.to_path_buf(),
            listing: Listing::Pending,
            keyframe_deg: options.keyframe_rad.to_degrees(),
            options,
            out: out.display().to_string(),
            report: None,
            error: None,
        }
    }

    pub fn topics(&self) -> &[Topic] {
        match &self.listing {
            Listing::Listed(l) => &l.topics,
            _ => &[],
        }
    }

    /// Picks each topic the way the command line does when it is not named.
    fn preselect(&mut self) {
        let topics = self.topics().to_vec();
        let pick = |types: &[&str], exclude: &[&str]| {
            pick_topic(&topics, None, types, "", exclude)
                .ok()
                .map(|i| topics[i].name.clone())
        };
        self.options.image_topic = pick(&[IMAGE, COMPRESSED_IMAGE], &[]);
        self.options.camera_info_topic = pick(&[CAMERA_INFO], &[]);
        // Ground truth by its usual names; the odometry is the only other one.
        self.options.gt_topic = topics
            .iter()
            .find(|t| {
                t.type_name == ODOMETRY
                    && t.count > 0
                    && ["ground_truth", "groundtruth", "/gt"]
                        .iter()
                        .any(|n| t.name.contains(n))
            })
            .map(|t| t.name.clone());
        let exclude: Vec<&str> = self.options.gt_topic.as_deref().into_iter().collect();
        self.options.odom_topic = pick(&[ODOMETRY], &exclude);
    }

    /// What stops an import from starting, in words; `None` when it can start.
    pub fn not_ready(&self) -> Option<&'static str> {
        if !matches!(self.listing, Listing::Listed(_)) {
            return Some("the bag's topics are not read yet");
        }
        if self.options.image_topic.is_none() {
            return Some("choose the image topic");
        }
        if self.options.camera_info_topic.is_none() {
            return Some("choose the camera info topic");
        }
        if self.options.odom_topic.is_none() {
            return Some("choose the odometry topic");
        }
        if self.options.odom_topic == self.options.gt_topic {
            return Some("odometry and ground truth must be different topics");
        }
        if self.out.trim().is_empty() {
            return Some("choose the survey folder to write");
        }
        None
    }
}

impl Studio {
    /// Opens the import dialog on a bag and starts reading its topics.
    pub fn start_bag_import(&mut self, bag: &Path) {
        // A rosbag2 folder's metadata.yaml stands for its folder.
        let bag = match bag.file_name() {
            Some(n) if n == "metadata.yaml" => bag.parent().unwrap_or(bag),
            _ => bag,
        };
        self.import_bag = Some(ImportDialog::new(bag));
        self.jobs.list_bag(bag.to_path_buf());
    }

    /// Starts the import the dialog describes.
    pub fn run_bag_import(&mut self) {
        let Some(dialog) = &mut self.import_bag else {
            return;
        };
        if dialog.not_ready().is_some() {
            return;
        }
        dialog.options.keyframe_rad = dialog.keyframe_deg.to_radians();
        dialog.report = None;
        dialog.error = None;
        let (bag, options) = (dialog.bag.clone(), dialog.options.clone());
        let out = PathBuf::from(dialog.out.trim());
        self.jobs.import_bag(bag, options, out);
    }

    pub fn bag_importing(&self) -> bool {
        self.jobs.is_running(JobKind::ImportBag)
    }

    pub(super) fn bag_listed(&mut self, result: Result<BagListing, String>) {
        let Some(dialog) = &mut self.import_bag else {
            return;
        };
        match result {
            Ok(listing) => {
                dialog.listing = Listing::Listed(listing);
                dialog.preselect();
            }
            Err(e) => dialog.listing = Listing::Failed(e),
        }
    }

    pub(super) fn bag_imported(&mut self, result: Result<(PathBuf, ImportReport), String>) {
        match result {
            Ok((out, report)) => {
                self.notify(format!("imported {}: {}", out.display(), report.describe()));
                if let Some(dialog) = &mut self.import_bag {
                    dialog.report = Some(report);
                }
                self.open_survey(&out);
            }
            Err(e) => {
                self.notify_error(format!("the bag import failed (nothing written): {e}"));
                if let Some(dialog) = &mut self.import_bag {
                    dialog.error = Some(e);
                }
            }
        }
    }
}
