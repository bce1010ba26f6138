//! What a simulation is asked for and what it records: the configuration (seed, size,
//! lens, texture, slip, markers, relief, the day of a later run) with its defaults, the
//! survey's name made from it, and the truths `simulation.json` keeps beside the survey.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which lens the simulated cameras have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimLens {
    Pinhole,
    Fisheye,
    /// A wide-angle pinhole (f = 220 px on 640 x 480, strong barrel distortion).
    Wide,
}

impl SimLens {
    pub fn name(self) -> &'static str {
        match self {
            SimLens::Pinhole => "pinhole",
            SimLens::Fisheye => "fisheye",
            SimLens::Wide => "wide-angle",
        }
    }
}

/// A simulated survey's name: what it is (length, lens, what is harsh about it, the
/// seed), so two simulations, or one and the bundled sample, are told apart.
pub fn survey_name(config: &SimConfig) -> String {
    let mut parts = vec![
        format!("{} m", clean_metres(config.length_m)),
        format!("{} lens", config.lens.name()),
    ];
    if config.cameras > 1 {
        parts.push(format!("{} cameras", config.cameras));
    }
    if config.slip {
        parts.push("slipping odometry".into());
    }
    if let Some(spacing) = config.marker_spacing_m.filter(|_| config.day < 2) {
        parts.push(format!("a marker every {} m", clean_metres(spacing)));
    }
    if !config.anchors || config.day >= 2 {
        parts.push("no anchors".into());
    }
    if config.texture.is_some() {
        parts.push("photographed texture".into());
    }
    if config.ceiling_rock_m > 0.0 {
        parts.push(format!("rock back ±{} m", config.ceiling_rock_m));
    } else if config.ceiling_relief_m == 0.0 {
        parts.push("flat ceiling".into());
    } else if config.ceiling_relief_m != default_relief() {
        parts.push(format!("relief {} m", config.ceiling_relief_m));
    }
    if config.query_speed_variation > 0.0 {
        parts.push(format!(
            "query speed ±{:.0} %",
            100.0 * config.query_speed_variation
        ));
    }
    if config.anchors && config.day < 2 {
        if config.anchor_sigma_m == 0.0 {
            parts.push("exact anchors".into());
        } else if config.anchor_sigma_m != default_anchor_sigma() {
            parts.push(format!("anchors ±{} m", config.anchor_sigma_m));
        }
    }
    if config.day >= 2 {
        parts.push(format!(
            "day {}: drift advanced, a patch of the back changed",
            config.day
        ));
    }
    parts.push(format!("seed {}", config.seed));
    format!("Simulated two-level mine ({})", parts.join(", "))
}

/// Metres as a user typed them: `30`, `2.5`.
fn clean_metres(m: f64) -> String {
    let rounded = (m * 100.0).round() / 100.0;
    format!("{rounded}")
}

/// How frames are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Png,
    Jpeg,
}

/// Everything that shapes a simulated survey. Defaults are documented per field.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SimConfig {
    pub seed: u64,
    /// Length of the upper main drift (the other galleries scale with it). Default 60 m.
    pub length_m: f64,
    /// Distance between reference frames along the mapping run. Default 0.5 m.
    pub reference_spacing_m: f64,
    /// Distance between query frames along the query run. Default 2.0 m.
    pub query_spacing_m: f64,
    /// Coarse-estimate noise for queries: axial, traverse (m) and heading (rad) sigmas.
    /// Default 0.5 m, 0.2 m, 3°.
    pub coarse_sigma: [f64; 3],
    pub lens: SimLens,
    /// 1 (a central camera) or 3 (left, middle, right, as on the first paper's truck).
    pub cameras: usize,
    pub image_format: ImageFormat,
    /// JPEG quality (1–100) when `image_format` is JPEG. Default 90.
    pub jpeg_quality: u8,
    /// Render and write the frames' images (off: only the tables, for fast tests of
    /// everything that needs no pixels). Default on.
    #[serde(default = "yes")]
    pub render_images: bool,
    /// Photograph used as ceiling albedo instead of the procedural texture.
    pub texture: Option<std::path::PathBuf>,
    /// Metres one photo pixel covers on the ceiling. Default: the photo's shorter side spans 6 m.
    pub texture_metres_per_pixel: Option<f64>,
    /// Wheel slip on the mapping run: over a stretch of the upper drift 6 % of its length
    /// long (from 40 % of the way along), odometry reports 60 % of the true motion.
    /// Default off.
    #[serde(default)]
    pub slip: bool,
    /// Survey marks (AprilTag 36h11) on the ceiling every this many metres along the
    /// mapping run, written to `markers.csv`. Default none.
    #[serde(default)]
    pub marker_spacing_m: Option<f64>,
    /// Edge of the marks' black square. Default 0.25 m.
    #[serde(default = "default_marker_size")]
    pub marker_size_m: f64,
    /// Write the operator's anchors (`anchors.csv` and a surveyed frame). Default on.
    #[serde(default = "yes")]
    pub anchors: bool,
    /// Which run of the mine: 1, the mapping and query runs of the first day; 2 and
    /// after, a later run a week apart each ([`later`]: the drift advanced, a patch of
    /// the back changed, another path and lighting, no anchors). Default 1.
    #[serde(default = "first_day")]
    pub day: u32,
    /// Height of the ceiling's relief over metres (the back is only roughly the plane
    /// the mosaic assumes; decimetre-scale relief in proportion). Default 0.03 m.
    #[serde(default = "default_relief")]
    pub ceiling_relief_m: f64,
    /// Standard deviation of a rock back's height, metres: bumps from decimetres to
    /// metres across and the over-break steps of blast rounds, in place of the smooth
    /// relief (see [`super::ceiling::Ceiling::with_rock`]). Default 0 (the smooth relief).
    #[serde(default)]
    pub ceiling_rock_m: f64,
    /// How much the query vehicle's speed varies about its mean of 2.5 m/s, as a
    /// fraction: a smooth profile over 8 and 21 m of the way (0.5: between about 1.25
    /// and 3.75 m/s). Default 0 (steady), not written then: a steady survey's
    /// `simulation.json` keeps its bytes.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub query_speed_variation: f64,
    /// Standard deviation of the operator's anchors' positions, per axis (their headings'
    /// is 0.1° per 3 mm of it). Default 0.003 m.
    #[serde(default = "default_anchor_sigma")]
    pub anchor_sigma_m: f64,
}

fn default_relief() -> f64 {
    super::ceiling::DEFAULT_RELIEF_M
}

fn default_anchor_sigma() -> f64 {
    DEFAULT_ANCHOR_SIGMA_M
}

/// How far the simulated anchors are from the truth, per axis, by default.
pub const DEFAULT_ANCHOR_SIGMA_M: f64 = 0.003;

fn first_day() -> u32 {
    1
}

fn default_marker_size() -> f64 {
    0.25
}

/// Where the mapping run slips, as fractions of the upper drift's length from the run's
/// start, and the fraction of the motion odometry reports there.
pub const SLIP_STRETCH: (f64, f64, f64) = (0.40, 0.46, 0.6);

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            length_m: 60.0,
            reference_spacing_m: 0.5,
            query_spacing_m: 2.0,
            coarse_sigma: [0.5, 0.2, 3f64.to_radians()],
            lens: SimLens::Pinhole,
            cameras: 1,
            image_format: ImageFormat::Png,
            jpeg_quality: 90,
            render_images: true,
            texture: None,
            texture_metres_per_pixel: None,
            slip: false,
            marker_spacing_m: None,
            marker_size_m: default_marker_size(),
            anchors: true,
            day: 1,
            ceiling_relief_m: default_relief(),
            ceiling_rock_m: 0.0,
            query_speed_variation: 0.0,
            anchor_sigma_m: default_anchor_sigma(),
        }
    }
}

fn yes() -> bool {
    true
}

/// The truths a simulation records in `simulation.json` beside the survey (readers of
/// the survey ignore the file; tests and evaluations use it).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SimTruth {
    pub config: SimConfig,
    pub rssi_d0_dbm: f64,
    pub eta: f64,
    pub sigma_db: f64,
    pub odometry_scale_error: f64,
    pub gyro_bias_rad_per_m: f64,
    /// A later run's changed patch of the back, `[x_min, y_min, x_max, y_max]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub changed_patch: Option<[f64; 4]>,
    /// The level of the changed patch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub changed_level: Option<String>,
    /// A later run's new stretch of the upper drift, `[x_from, x_to]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extension_x: Option<[f64; 2]>,
}

/// Reads `simulation.json` from a simulated survey.
pub fn read_truth(survey_root: &Path) -> Option<SimTruth> {
    let text = std::fs::read_to_string(survey_root.join("simulation.json")).ok()?;
    serde_json::from_str(&text).ok()
}
