//! The survey log `timtam-survey/1`: a folder with a manifest, frames and optional
//! anchors, Wi-Fi and pose-graph files. [`Survey::load`] reads and validates all of it;
//! [`SurveyData::write`] writes it back. See `docs/src/formats/survey.md` for the format.

pub mod control;
pub mod curation;
pub mod decoded;
mod g2o;
pub mod levels;
mod manifest;
pub mod markers;
mod read;
pub(crate) mod table;
mod write;

pub use control::ControlPoint;
pub use curation::{Exclusion, Mask, MaskKind};
pub use g2o::{G2oGraph, G2oVertex, parse_g2o, write_g2o};
pub use levels::gallery_levels;
pub use manifest::{Manifest, manifest_to_json};
pub use markers::{Marker, MarkerFamily};

use crate::camera::Camera;
use crate::error::{Location, Result, Warning};
use crate::geometry::Pose2;
use rayon::prelude::*;
use read::{read_access_points, read_anchors, read_frames, read_galleries, read_graph, read_rssi};
use std::path::{Path, PathBuf};

pub const SURVEY_FORMAT: &str = "timtam-survey/1";

/// What a frame is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Builds the map.
    Reference,
    /// To be localised against the map.
    Query,
}

impl Role {
    pub fn as_str(&self) -> &'static str {
        match self {
            Role::Reference => "reference",
            Role::Query => "query",
        }
    }
}

/// A surveyed position with an optional heading (heading-free anchors fix position only).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AnchorPose {
    pub x: f64,
    pub y: f64,
    pub theta: Option<f64>,
}

/// One row of `frames.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub frame_id: String,
    pub time_s: f64,
    /// Index into [`Manifest::cameras`].
    pub camera: usize,
    /// Image path relative to the survey folder.
    pub image: String,
    pub role: Role,
    /// The mine level; `None` when the survey has a single, unnamed level.
    pub level: Option<String>,
    /// Vehicle pose from odometry, in odometry's own drifting frame.
    pub odom: Option<Pose2>,
    /// Surveyed world pose of the vehicle (makes a reference frame an anchor).
    pub surveyed: Option<AnchorPose>,
    /// Coarse world estimate (query frames).
    pub coarse: Option<Pose2>,
    /// How uncertain the coarse estimate is (the `coarse_sigma_*` columns).
    pub coarse_sigma: Option<CoarseSigma>,
    /// Ground truth: evaluation only.
    pub gt: Option<Pose2>,
}

/// One-sigma uncertainty of a coarse pose: along and across its heading (metres) and of
/// its heading (radians). The refinement searches `refine.window_sigmas` of them.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CoarseSigma {
    pub axial_m: f64,
    pub traverse_m: f64,
    pub theta_rad: f64,
}

impl Frame {
    /// A reference frame with only its odometry (no image, level, survey or truth):
    /// for pose-graph work that needs no pictures.
    pub fn odometry_only(frame_id: String, time_s: f64, odom: Pose2) -> Frame {
        Frame {
            frame_id,
            time_s,
            camera: 0,
            image: String::new(),
            role: Role::Reference,
            level: None,
            odom: Some(odom),
            surveyed: None,
            coarse: None,
            coarse_sigma: None,
            gt: None,
        }
    }
}

/// One row of `anchors.csv`: the operator fixes `frame_id` at a surveyed pose.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Anchor {
    pub frame_id: String,
    pub pose: AnchorPose,
    /// How well the pose is known (position in metres, heading in radians); `None`: a
    /// surveyed anchor, at the adjustment's anchor sigmas. Marker sightings carry their
    /// own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<[f64; 2]>,
}

/// One row of `access_points.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct AccessPoint {
    /// Lower-cased BSSID.
    pub bssid: String,
    pub position: [f64; 3],
    /// Horizontal wall normal pointing into the gallery (as given; may be zero).
    pub normal: [f64; 2],
    pub gallery: String,
    pub rssi_d0_dbm: Option<f64>,
    pub eta: Option<f64>,
}

/// One row of `galleries.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Gallery {
    pub gallery: String,
    pub z_min: f64,
    pub z_max: f64,
    pub width_m: f64,
}

/// One AP heard in a scan.
#[derive(Clone, Debug, PartialEq)]
pub struct RssiReading {
    pub bssid: String,
    pub rssi_dbm: f64,
}

/// All rows of `rssi.csv` with the same `time_s`.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    pub time_s: f64,
    pub readings: Vec<RssiReading>,
    /// The receiver's true position, when known (evaluation and model fitting only).
    pub gt: Option<[f64; 3]>,
}

/// A pose-graph node (`nodes.csv` or a g2o vertex).
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub node_id: String,
    pub position: [f64; 3],
    pub gallery: Option<String>,
}

/// The mine's pose graph: nodes and undirected edges (indices into `nodes`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseGraph {
    pub nodes: Vec<Node>,
    pub edges: Vec<(usize, usize)>,
}

impl PoseGraph {
    pub fn node_index(&self, node_id: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.node_id == node_id)
    }
}

/// A frame left out of processing, with the reason.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SkippedFrame {
    pub frame_id: String,
    pub reason: String,
}

/// The content of a survey log, independent of where it lives.
#[derive(Clone, Debug, Default)]
pub struct SurveyData {
    pub manifest: Manifest,
    pub frames: Vec<Frame>,
    pub anchors: Vec<Anchor>,
    pub access_points: Vec<AccessPoint>,
    pub galleries: Vec<Gallery>,
    pub scans: Vec<Scan>,
    pub graph: Option<PoseGraph>,
    /// Frames a curator left out of the map (`exclusions.csv`).
    pub exclusions: Vec<Exclusion>,
    /// Polygons where no frame maps or refinement does not look (`masks.geojson`).
    pub masks: Vec<Mask>,
    /// Surveyed fiducial markers on the ceiling (`markers.csv`).
    pub markers: Vec<Marker>,
    /// Points known in the survey's frame and the mine grid (`control.csv`).
    pub control: Vec<ControlPoint>,
}

/// A loaded survey log: its content, its folder, and what was wrong but not fatal.
#[derive(Clone, Debug)]
pub struct Survey {
    pub root: PathBuf,
    pub data: SurveyData,
    /// Frames whose image is missing, undecodable or of the wrong size.
    pub skipped: Vec<SkippedFrame>,
    pub warnings: Vec<Warning>,
    /// The frames' images decoded so far, shared by the stages of a build.
    pub decoded: decoded::DecodedFrames,
}

/// What [`Survey::load`] checks about images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageCheck {
    /// Read each image's header: missing, undecodable or wrong-size images skip the frame.
    Headers,
    /// Do not touch images (fast; failures then surface when frames are decoded).
    None,
}

impl std::ops::Deref for Survey {
    type Target = SurveyData;
    fn deref(&self) -> &SurveyData {
        &self.data
    }
}

impl Survey {
    /// The survey with `anchors` in place of its own: `anchors.csv` and the surveyed
    /// poses of `frames.csv` (which an editor's anchors are seeded from) give way.
    pub fn with_anchors(&self, anchors: Vec<Anchor>) -> Survey {
        let mut out = self.clone();
        out.data.anchors = anchors;
        for f in out.data.frames.iter_mut() {
            f.surveyed = None;
        }
        out
    }

    /// The survey with these query frames' coarse estimates replaced (an operator's
    /// initial poses); frames not named keep theirs.
    pub fn with_coarse_poses(&self, poses: &std::collections::BTreeMap<String, Pose2>) -> Survey {
        let mut out = self.clone();
        for f in out.data.frames.iter_mut() {
            if let Some(p) = poses.get(&f.frame_id) {
                f.coarse = Some(*p);
            }
        }
        out
    }

    /// Loads and validates a survey folder, checking every image header.
    pub fn load(root: &Path) -> Result<Survey> {
        Self::load_with(root, ImageCheck::Headers)
    }

    pub fn load_with(root: &Path, check: ImageCheck) -> Result<Survey> {
        let mut warnings = Vec::new();
        let manifest = manifest::read(&root.join("survey.json"))?;
        let frames = read_frames(&root.join("frames.csv"), &manifest)?;
        let mut data = SurveyData {
            manifest,
            frames,
            ..Default::default()
        };
        let path = root.join("anchors.csv");
        if path.exists() {
            data.anchors = read_anchors(&path, &data.frames, &mut warnings)?;
        }
        let path = root.join("galleries.csv");
        if path.exists() {
            data.galleries = read_galleries(&path)?;
        }
        let path = root.join("access_points.csv");
        if path.exists() {
            data.access_points = read_access_points(&path, &data.galleries, &mut warnings)?;
        }
        let path = root.join("rssi.csv");
        if path.exists() {
            data.scans = read_rssi(&path, &mut warnings)?;
        }
        data.graph = read_graph(root, &data.galleries, &mut warnings)?;
        let path = root.join("markers.csv");
        if path.exists() {
            data.markers = markers::read_markers(&path, &data.frames)?;
        }
        let path = root.join("control.csv");
        if path.exists() {
            data.control = control::read_control(&path)?;
        }
        let path = root.join("exclusions.csv");
        if path.exists() {
            data.exclusions = curation::read_exclusions(&path, &data.frames)?;
        }
        let path = root.join("masks.geojson");
        if path.exists() {
            data.masks = curation::read_masks(&path, &data.frames)?;
        }
        let mut survey = Survey {
            root: root.to_path_buf(),
            data,
            skipped: Vec::new(),
            warnings,
            decoded: Default::default(),
        };
        survey.apply_exclusions();
        survey.check_image_paths();
        if check == ImageCheck::Headers {
            survey.check_images();
        }
        Ok(survey)
    }

    /// Absolute path of a frame's image.
    pub fn image_path(&self, frame: &Frame) -> PathBuf {
        self.root.join(&frame.image)
    }

    /// A frame's image as grey levels, decoded once for every stage that asks
    /// ([`decoded`]); the error says why it could not be read.
    pub fn frame_image(
        &self,
        frame: &Frame,
    ) -> std::result::Result<std::sync::Arc<crate::imageio::GrayImage>, String> {
        self.decoded.get(&self.image_path(frame))
    }

    pub fn camera(&self, frame: &Frame) -> &Camera {
        &self.manifest.cameras[frame.camera]
    }

    /// Whether a frame was skipped at load.
    pub fn is_skipped(&self, frame_id: &str) -> bool {
        self.skipped.iter().any(|s| s.frame_id == frame_id)
    }

    /// Records a frame as skipped (with a warning naming it), once.
    pub fn skip(&mut self, frame_id: &str, reason: String) {
        if self.is_skipped(frame_id) {
            return;
        }
        self.warnings.push(Warning {
            location: self.root.join("frames.csv").display().to_string(),
            message: format!("frame `{frame_id}` skipped: {reason}"),
        });
        self.skipped.push(SkippedFrame {
            frame_id: frame_id.to_string(),
            reason,
        });
    }

    /// Whether a curator left the frame out of the map.
    pub fn is_excluded(&self, frame_id: &str) -> bool {
        self.data.exclusions.iter().any(|e| e.frame_id == frame_id)
    }

    /// Excluded frames are skipped, with their reason (before anything else can skip
    /// them, so that the report says why a curator took them out).
    fn apply_exclusions(&mut self) {
        let excluded: Vec<(String, String)> = self
            .data
            .exclusions
            .iter()
            .map(|e| (e.frame_id.clone(), e.reason.clone()))
            .collect();
        for (frame_id, reason) in excluded {
            let why = if reason.is_empty() {
                "excluded (exclusions.csv)".to_string()
            } else {
                format!("excluded (exclusions.csv): {reason}")
            };
            self.skip(&frame_id, why);
        }
    }

    /// The survey with `exclusions` in place of its own (a curator's edits): the frames
    /// skipped for an exclusion are those of the new list.
    pub fn with_exclusions(&self, exclusions: Vec<Exclusion>) -> Survey {
        let mut out = self.clone();
        let old: Vec<String> = out
            .data
            .exclusions
            .iter()
            .map(|e| e.frame_id.clone())
            .collect();
        out.skipped
            .retain(|s| !(old.contains(&s.frame_id) && s.reason.starts_with("excluded")));
        out.warnings
            .retain(|w| !w.message.contains("skipped: excluded"));
        out.data.exclusions = exclusions;
        out.apply_exclusions();
        out
    }

    /// The survey with `masks` in place of its own.
    pub fn with_masks(&self, masks: Vec<Mask>) -> Survey {
        let mut out = self.clone();
        out.data.masks = masks;
        out
    }

    /// Frames whose image path leaves the survey folder (absolute, or `..` above it)
    /// are skipped, with a warning that names the file, the line and the path.
    fn check_image_paths(&mut self) {
        let csv = self.root.join("frames.csv");
        let escaping: Vec<(usize, String, String)> = self
            .data
            .frames
            .iter()
            .enumerate()
            .filter_map(|(i, f)| {
                crate::io::contained(&f.image)
                    .err()
                    .map(|why| (i, f.frame_id.clone(), why))
            })
            .collect();
        for (i, frame_id, why) in escaping {
            // Line 1 is the header.
            let at = Location::field(&csv, Some(i as u64 + 2), "image");
            self.warnings.push(Warning::new(
                &at,
                format!("frame `{frame_id}` skipped: its image {why}"),
            ));
            self.skipped.push(SkippedFrame {
                frame_id,
                reason: format!("its image {why}"),
            });
        }
    }

    fn check_images(&mut self) {
        let problems: Vec<(String, String)> = self
            .data
            .frames
            .par_iter()
            .filter(|frame| !self.skipped.iter().any(|s| s.frame_id == frame.frame_id))
            .filter_map(|frame| {
                let camera = &self.data.manifest.cameras[frame.camera];
                let expected = (camera.intrinsics.width, camera.intrinsics.height);
                check_image_header(&self.root.join(&frame.image), expected)
                    .err()
                    .map(|reason| (frame.frame_id.clone(), reason))
            })
            .collect();
        for (frame_id, reason) in problems {
            self.skip(&frame_id, reason);
        }
    }

    /// The frames of a role skipped at load, with the reasons.
    pub fn skipped_frames(&self, role: Role) -> Vec<SkippedFrame> {
        self.skipped
            .iter()
            .filter(|s| {
                self.data
                    .frames
                    .iter()
                    .any(|f| f.frame_id == s.frame_id && f.role == role)
            })
            .cloned()
            .collect()
    }

    /// Frames of a role that were not skipped.
    pub fn usable_frames(&self, role: Role) -> impl Iterator<Item = (usize, &Frame)> {
        self.data
            .frames
            .iter()
            .enumerate()
            .filter(move |(_, f)| f.role == role && !self.is_skipped(&f.frame_id))
    }
}

/// Checks that an image exists, has a decodable header and the camera's size.
pub fn check_image_header(path: &Path, expected: (u32, u32)) -> std::result::Result<(), String> {
    if !path.exists() {
        return Err(format!("image {} does not exist", path.display()));
    }
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| format!("image {} cannot be read: {e}", path.display()))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| format!("image {} cannot be decoded: {e}", path.display()))?;
    if (w, h) != expected {
        return Err(format!(
            "image {} is {w}x{h}, its camera is {}x{}",
            path.display(),
            expected.0,
            expected.1
        ));
    }
    Ok(())
}

impl SurveyData {
    /// Every anchor of the survey: rows of `anchors.csv`, then reference frames with a
    /// surveyed pose in `frames.csv` (an `anchors.csv` row wins for the same frame).
    pub fn all_anchors(&self) -> Vec<Anchor> {
        let mut out = self.anchors.clone();
        for f in &self.frames {
            if let (Role::Reference, Some(pose)) = (f.role, f.surveyed)
                && !out.iter().any(|a| a.frame_id == f.frame_id)
            {
                out.push(Anchor {
                    sigma: None,
                    frame_id: f.frame_id.clone(),
                    pose,
                });
            }
        }
        out
    }

    /// The distinct levels, in order of first appearance.
    pub fn levels(&self) -> Vec<Option<String>> {
        let mut out: Vec<Option<String>> = Vec::new();
        for f in &self.frames {
            if !out.contains(&f.level) {
                out.push(f.level.clone());
            }
        }
        out
    }
}
