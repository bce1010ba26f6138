//! `PARAMS.json`: every tunable of the mosaic, the refinement and the Wi-Fi model, with
//! documented defaults. A file may give only some keys; an unknown key or an
//! out-of-range value is an error naming it.

use crate::error::{FormatError, Location, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

mod fields;
pub use fields::ParamField;

/// Mosaic building (spec §4.1–4.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MosaicParams {
    /// Metres per mosaic pixel. Default 0.01.
    pub resolution_m: f64,
    /// Patch-normalisation window, pixels (odd). Default 21 (21 cm at 1 cm/px: wide
    /// enough to keep the mid-scale texture that survives lighting changes).
    pub l_patch: u32,
    /// Patch-normalisation gain for reference frames. Default 2.0.
    pub gamma_r: f64,
    /// Accordance tolerance: dark is `<= 127 - tau`, bright `>= 127 + tau`. Default 10.
    pub tau: f64,
    /// Tile edge, pixels, for storage and drawing. Default 256.
    pub tile_px: u32,
    /// Tiles kept in memory per level before the least recently used spill to disk.
    /// Default 2048 (512 MiB at 256 px tiles).
    pub max_resident_tiles: usize,
    /// The largest level a build accepts, in pixels of its bounding box (a map holds and
    /// writes full-level layers of that size, about 4 bytes a pixel); checked before
    /// anything is allocated. Default 1 000 000 000 (10 km² at 1 cm/px).
    pub max_level_pixels: u64,
    /// A frame is mosaicked where its lens samples the back at most this many times as
    /// coarsely as on its axis ([`crate::preprocess::ProjectionTable::within_stretch`]).
    /// Default 3: a fisheye keeps the back within 55° of its axis, where the rest of
    /// its image sees the back a few pixels to the decimetre at a grazing angle;
    /// pinhole lenses keep their whole image.
    pub max_stretch: f64,
}

impl Default for MosaicParams {
    fn default() -> Self {
        Self {
            resolution_m: 0.01,
            l_patch: 21,
            gamma_r: 2.0,
            tau: 10.0,
            tile_px: 256,
            max_resident_tiles: 2048,
            max_level_pixels: 1_000_000_000,
            max_stretch: 3.0,
        }
    }
}

/// Refinement of query poses against the mosaic (spec §4.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineParams {
    /// Patch-normalisation gain for query frames. Default 2.0.
    pub gamma_q: f64,
    /// Search half-range along the coarse heading, metres. Default 1.0.
    pub axial_m: f64,
    /// Search half-range across the coarse heading, metres. Default 0.5.
    pub traverse_m: f64,
    /// Heading search half-range, radians. Default 0.0524 (3°).
    pub rot_rad: f64,
    /// Heading step, radians. Default 0.0087 (0.5°).
    pub rot_step_rad: f64,
    /// Score by name: `paper_sad` (the first paper's baseline) or `zncc` (1 - weighted
    /// zero-mean normalised cross-correlation). Default `paper_sad`.
    pub score: ScoreKind,
    /// Confidence by name: `calibrated` (the probability that the fit is within 10 cm,
    /// from the map's own calibration where it has one, else the model fitted on
    /// rendered photographs) or `ratio` (the spec's baseline, `1 - best/alt`). Default
    /// `calibrated`.
    pub confidence: ConfidenceKind,
    /// Confidence needed to apply a refinement. Its default follows the confidence:
    /// 0.9 for `calibrated` (a probability), 0.1 for `ratio`.
    pub threshold: f64,
    /// Runner-up candidates must lie further than this from the best, metres. Default 0.1.
    pub exclusion_m: f64,
    /// Minimum overlap (fraction of the query's valid pixels) of a candidate. Default 0.5.
    pub min_overlap: f64,
    /// Where a coarse pose carries sigmas (the survey's `coarse_sigma_*` columns, the
    /// Wi-Fi stage's covariance, the evaluation's simulated noise), the window covers
    /// this many of them on each axis; `axial_m`, `traverse_m` and `rot_rad` stand where
    /// none are known. Default 3.
    pub window_sigmas: f64,
    /// Size of the central part of a query frame that is matched, metres along the
    /// camera's forward axis. Default 3.0.
    pub query_width_m: f64,
    /// The same across (the camera's left axis). Default 2.0.
    pub query_height_m: f64,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            gamma_q: 2.0,
            axial_m: 1.0,
            traverse_m: 0.5,
            rot_rad: 0.0524,
            rot_step_rad: 0.0087,
            score: ScoreKind::PaperSad,
            confidence: ConfidenceKind::Calibrated,
            threshold: ConfidenceKind::Calibrated.default_threshold(),
            exclusion_m: 0.1,
            min_overlap: 0.5,
            window_sigmas: 3.0,
            query_width_m: 3.0,
            query_height_m: 2.0,
        }
    }
}

/// How a refinement candidate is scored (lower is better): `refine.score`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScoreKind {
    /// The first paper's: W-weighted mean absolute difference over valid pixels.
    #[default]
    PaperSad,
    /// `1 - ZNCC`, the W-weighted zero-mean normalised cross-correlation: insensitive
    /// to the contrast and brightness differences a new lamp or exposure brings.
    Zncc,
}

impl ScoreKind {
    pub const ALL: [ScoreKind; 2] = [ScoreKind::PaperSad, ScoreKind::Zncc];

    /// The name `PARAMS.json` and the reports use.
    pub fn name(&self) -> &'static str {
        match self {
            ScoreKind::PaperSad => "paper_sad",
            ScoreKind::Zncc => "zncc",
        }
    }

    pub fn from_name(name: &str) -> Option<ScoreKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

impl std::fmt::Display for ScoreKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How sure a refinement is of its best fit: `refine.confidence`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConfidenceKind {
    /// `1 - best / alt`, `alt` the best score further than `exclusion_m` from the best.
    Ratio,
    /// The probability that the fit is within 10 cm of the truth, from the margin over
    /// the best distinct basin against the surface's noise, the peak's depth, the
    /// full-resolution margin, the overlap and the sharpness (`refine::FitFeatures`),
    /// calibrated on rendered photographs or on the map itself (`timtam calibrate`).
    /// Its threshold reads as a probability.
    #[default]
    Calibrated,
}

impl ConfidenceKind {
    pub const ALL: [ConfidenceKind; 2] = [ConfidenceKind::Ratio, ConfidenceKind::Calibrated];

    /// The name `PARAMS.json` and the reports use.
    pub fn name(&self) -> &'static str {
        match self {
            ConfidenceKind::Ratio => "ratio",
            ConfidenceKind::Calibrated => "calibrated",
        }
    }

    pub fn from_name(name: &str) -> Option<ConfidenceKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// `refine.threshold` where a file names this confidence and no threshold.
    pub fn default_threshold(&self) -> f64 {
        match self {
            ConfidenceKind::Ratio => 0.1,
            ConfidenceKind::Calibrated => 0.9,
        }
    }
}

impl std::fmt::Display for ConfidenceKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Registration of reference frames against each other (spec §4.2, v2): each frame is
/// registered to the frames after it and to frames of other passes over the same
/// ceiling, and the registrations join odometry and anchors in the pose solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterParams {
    /// How many following frames of the same camera each frame is registered to; 0
    /// turns registration off. Default 2.
    pub neighbours: u32,
    /// At most this many frames of other passes (loops, a drift driven twice) each
    /// frame is registered to. Default 2.
    pub loop_pairs: u32,
    /// Search half-range along the vehicle's heading around odometry's relative pose,
    /// metres: wide enough for wheel slip. Default 0.3.
    pub axial_m: f64,
    /// Search half-range across it, metres. Default 0.15.
    pub traverse_m: f64,
    /// Heading search half-range, radians. Default 0.035 (2°).
    pub rot_rad: f64,
    /// Heading step, radians: finer than the refinement's, since a registration's
    /// heading carries over the whole map. Default 0.0035 (0.2°).
    pub rot_step_rad: f64,
    /// Confidence (`1 - best/alt`) a registration needs to become an edge. Default 0.15.
    pub min_confidence: f64,
    /// Divide each camera's flat field (the mean of its frames) out of the frames
    /// before registering them. Default on.
    pub flat_field: bool,
    /// Refine each rigid registration by the affine misfit of the two frames, whose
    /// rotation the ceiling's relief cannot bias, and hold the position across the
    /// motion to the fit's own sigma. Default on.
    pub affine: bool,
    /// Correct each registration's length by the ceiling's depth over its frames'
    /// footprints, pieced together along the survey from the affine misfits' stretch
    /// ([`crate::register::relief`]). Needs `flat_field` (without it the stretch reads
    /// the lamp's falloff, not the ceiling). Default on.
    pub relief: bool,
}

impl Default for RegisterParams {
    fn default() -> Self {
        Self {
            neighbours: 2,
            loop_pairs: 2,
            axial_m: 0.3,
            traverse_m: 0.15,
            rot_rad: 0.035,
            rot_step_rad: 0.0035,
            min_confidence: 0.15,
            flat_field: true,
            affine: true,
            relief: true,
        }
    }
}

/// Change between runs (spec §4.7): where a later run's ceiling conflicts with the map
/// of the runs before it. The two mosaics are compared in square cells; a cell where
/// enough of the pixels both see conflict under the accordance rule is changed, and a
/// connected area of changed cells at least `min_area_m2` large is a change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChangeParams {
    /// The smallest connected changed area reported, m². Default 0.5 (smaller
    /// conflicts are noise: a loose rock, a cable moved).
    pub min_area_m2: f64,
    /// Edge of the comparison cells, metres. Default 0.1.
    pub cell_m: f64,
    /// Fraction of the pixels both runs see around a cell (3 x 3 cells) that must
    /// conflict under the accordance rule for the cell to be changed. Default 0.03
    /// (the same ceiling conflicts on under 1 % of its pixels across runs; a
    /// re-sprayed patch on about a tenth: mosaics are averages, and many of their
    /// pixels are neither dark nor bright).
    pub min_conflict: f64,
    /// The highest correlation of the two runs' mosaics around a changed cell. Default
    /// 0.4 (the same ceiling on another day, under other lamps, correlates at 0.8 and
    /// more; a changed surface near 0).
    pub max_correlation: f64,
    /// A change is an area at least this wide, metres: the changed cells are opened
    /// with a square this wide, so that strips (a hanging cable or pipe conflicts
    /// along the strip where it is seen from another side, whatever the displacement)
    /// are not changes. Default 0.5.
    pub min_width_m: f64,
}

impl Default for ChangeParams {
    fn default() -> Self {
        Self {
            min_area_m2: 0.5,
            cell_m: 0.1,
            min_conflict: 0.03,
            max_correlation: 0.4,
            min_width_m: 0.5,
        }
    }
}

/// The survey-to-grid transform's model (spec §4.9, v3; `--rigid-grid`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GridModel {
    /// Rotation, translation and scale: the least-squares 2-D similarity.
    #[default]
    Similarity,
    /// Rotation and translation, the scale held at 1.
    Rigid,
}

/// The mine grid (spec §4.9, v3): how `control.csv` is fitted.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridParams {
    /// Default `similarity`; `rigid` holds the scale at 1.
    pub model: GridModel,
}

/// Wi-Fi path-loss model (spec §4.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WifiParams {
    /// RSSI at 1 m, dBm. Default -40.
    pub rssi_d0_dbm: f64,
    /// Path-loss exponent. Default 2.0.
    pub eta: f64,
    /// Shadowing standard deviation, dB. Default 4.0.
    pub sigma_db: f64,
    /// Per-AP models by lower-case BSSID (as `timtam rssi-fit` writes them); they take
    /// precedence over `access_points.csv`'s columns and the global values. Default empty.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub per_ap: std::collections::BTreeMap<String, ApModel>,
}

/// One access point's own path-loss model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApModel {
    pub rssi_d0_dbm: f64,
    pub eta: f64,
}

impl Default for WifiParams {
    fn default() -> Self {
        Self {
            rssi_d0_dbm: -40.0,
            eta: 2.0,
            sigma_db: 4.0,
            per_ap: Default::default(),
        }
    }
}

/// What is wrong with one parameter (`key` empty where the whole file is wrong).
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    pub key: String,
    pub message: String,
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.key.is_empty() {
            f.write_str(&self.message)
        } else {
            write!(f, "`{}`: {}", self.key, self.message)
        }
    }
}

/// The back's relief (spec §4.3.1, v3): estimated from the overlap of reference frames
/// with their poses, and used wherever a pixel is mapped to the back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReliefParams {
    /// Estimate the relief where frames overlap and project the mosaic's frames onto it
    /// (off: the back is the nominal plane). Needs registration (`register.neighbours`
    /// above 0). Default off: it costs several times the rest of a build.
    pub estimate: bool,
    /// Edge of the relief's grid cells, metres. Default 0.1.
    pub cell_m: f64,
}

impl Default for ReliefParams {
    fn default() -> Self {
        Self {
            estimate: false,
            cell_m: 0.1,
        }
    }
}

/// All tunables.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    pub mosaic: MosaicParams,
    pub refine: RefineParams,
    pub wifi: WifiParams,
    pub register: RegisterParams,
    pub change: ChangeParams,
    pub grid: GridParams,
    pub relief: ReliefParams,
}

impl Params {
    /// Reads a (possibly partial) parameters file and validates it.
    pub fn load(path: &Path) -> Result<Params> {
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Params> {
        // An object, possibly empty: serde would take a list (`[]`) for the struct too.
        let trimmed = text.trim_start_matches('\u{feff}').trim_start();
        if !trimmed.starts_with('{') {
            return Err(FormatError::invalid(
                Location::file(path),
                "PARAMS.json must be a JSON object of sections (`{\"mosaic\": {...}}`)",
            ));
        }
        let mut params: Params = FormatError::parse_json(path, text)?;
        // A file that names a confidence and no threshold takes that confidence's.
        let doc: serde_json::Value = FormatError::parse_json(path, text)?;
        let refine = &doc["refine"];
        if refine.get("confidence").is_some() && refine.get("threshold").is_none() {
            params.refine.threshold = params.refine.confidence.default_threshold();
        }
        params.validate().map_err(|(field, message)| {
            FormatError::invalid(Location::field(path, None, field), message)
        })?;
        Ok(params)
    }

    /// Checks every value's range; the error names the key (`mosaic.l_patch`).
    pub fn validate(&self) -> std::result::Result<(), (String, String)> {
        match self.range_errors().into_iter().next() {
            Some(e) => Err((e.key, e.message)),
            None => Ok(()),
        }
    }

    /// Every value out of its range, each with its key path.
    pub fn range_errors(&self) -> Vec<FieldError> {
        let m = &self.mosaic;
        let r = &self.refine;
        let w = &self.wifi;
        let g = &self.register;
        let c = &self.change;
        let checks: [(&str, bool, &str); 36] = [
            (
                "relief.cell_m",
                self.relief.cell_m.is_finite()
                    && (0.02..=0.1).contains(&self.relief.cell_m)
                    && self.relief.cell_m >= 2.0 * m.resolution_m,
                "must be between 0.02 and 0.1 m, and at least two of mosaic.resolution_m",
            ),
            (
                "change.min_width_m",
                c.min_width_m.is_finite() && (0.0..=20.0).contains(&c.min_width_m),
                "must be between 0 and 20 m",
            ),
            (
                "change.max_correlation",
                c.max_correlation.is_finite() && (-1.0..=1.0).contains(&c.max_correlation),
                "must be between -1 and 1",
            ),
            (
                "change.min_area_m2",
                c.min_area_m2.is_finite() && (0.0..=10_000.0).contains(&c.min_area_m2),
                "must be between 0 and 10000 m²",
            ),
            (
                "change.cell_m",
                c.cell_m.is_finite()
                    && (0.01..=2.0).contains(&c.cell_m)
                    && c.cell_m >= m.resolution_m,
                "must be between 0.01 and 2 m, and no finer than mosaic.resolution_m",
            ),
            (
                "change.min_conflict",
                c.min_conflict.is_finite() && c.min_conflict > 0.0 && c.min_conflict <= 1.0,
                "must be in (0, 1]",
            ),
            (
                "register.rot_step_rad",
                g.rot_step_rad.is_finite() && g.rot_step_rad > 1e-5 && g.rot_step_rad <= 0.1,
                "must be in (1e-5, 0.1]",
            ),
            (
                "register.neighbours",
                g.neighbours <= 8,
                "must be 0 (off) to 8",
            ),
            ("register.loop_pairs", g.loop_pairs <= 8, "must be 0 to 8"),
            (
                "register.axial_m",
                g.axial_m.is_finite() && (0.01..=5.0).contains(&g.axial_m),
                "must be between 0.01 and 5 m",
            ),
            (
                "register.traverse_m",
                g.traverse_m.is_finite() && (0.01..=5.0).contains(&g.traverse_m),
                "must be between 0.01 and 5 m",
            ),
            (
                "register.rot_rad",
                g.rot_rad.is_finite() && (0.0..=0.5).contains(&g.rot_rad),
                "must be between 0 and 0.5 rad",
            ),
            (
                "register.min_confidence",
                g.min_confidence.is_finite() && (0.0..=1.0).contains(&g.min_confidence),
                "must be between 0 and 1",
            ),
            (
                "mosaic.resolution_m",
                m.resolution_m.is_finite() && (0.001..=1.0).contains(&m.resolution_m),
                "must be between 0.001 and 1 m",
            ),
            (
                "mosaic.l_patch",
                m.l_patch % 2 == 1 && (3..=255).contains(&m.l_patch),
                "must be odd, 3 to 255",
            ),
            (
                "mosaic.gamma_r",
                m.gamma_r.is_finite() && m.gamma_r > 0.0 && m.gamma_r <= 100.0,
                "must be in (0, 100]",
            ),
            (
                "mosaic.tau",
                m.tau.is_finite() && (0.0..=127.0).contains(&m.tau),
                "must be between 0 and 127",
            ),
            (
                "mosaic.tile_px",
                (32..=4096).contains(&m.tile_px),
                "must be 32 to 4096",
            ),
            (
                "mosaic.max_resident_tiles",
                m.max_resident_tiles >= 16,
                "must be at least 16",
            ),
            (
                "mosaic.max_level_pixels",
                (1_000_000..=1_000_000_000_000).contains(&m.max_level_pixels),
                "must be from 1e6 to 1e12 pixels",
            ),
            (
                "mosaic.max_stretch",
                m.max_stretch.is_finite() && (1.5..=1000.0).contains(&m.max_stretch),
                "must be between 1.5 and 1000",
            ),
            (
                "refine.gamma_q",
                r.gamma_q.is_finite() && r.gamma_q > 0.0 && r.gamma_q <= 100.0,
                "must be in (0, 100]",
            ),
            (
                "refine.axial_m",
                r.axial_m.is_finite() && (0.0..=100.0).contains(&r.axial_m),
                "must be between 0 and 100 m",
            ),
            (
                "refine.traverse_m",
                r.traverse_m.is_finite() && (0.0..=100.0).contains(&r.traverse_m),
                "must be between 0 and 100 m",
            ),
            (
                "refine.rot_rad",
                r.rot_rad.is_finite() && (0.0..=std::f64::consts::PI).contains(&r.rot_rad),
                "must be between 0 and pi",
            ),
            (
                "refine.rot_step_rad",
                r.rot_step_rad.is_finite() && r.rot_step_rad > 1e-5 && r.rot_step_rad <= 1.0,
                "must be in (1e-5, 1]",
            ),
            (
                "refine.threshold",
                r.threshold.is_finite() && (0.0..=1.0).contains(&r.threshold),
                "must be between 0 and 1",
            ),
            (
                "refine.threshold",
                r.confidence != ConfidenceKind::Calibrated || r.threshold >= 0.5,
                "the calibrated confidence is a probability: below 0.5 it applies fits more likely wrong than right (0.9 is a good start)",
            ),
            (
                "refine.exclusion_m",
                r.exclusion_m.is_finite() && (0.0..=100.0).contains(&r.exclusion_m),
                "must be between 0 and 100 m",
            ),
            (
                "refine.min_overlap",
                r.min_overlap.is_finite() && r.min_overlap > 0.0 && r.min_overlap <= 1.0,
                "must be in (0, 1]",
            ),
            (
                "refine.window_sigmas",
                r.window_sigmas.is_finite() && r.window_sigmas > 0.0 && r.window_sigmas <= 10.0,
                "must be in (0, 10]",
            ),
            (
                "refine.query_width_m",
                r.query_width_m.is_finite() && r.query_width_m >= 0.2 && r.query_width_m <= 50.0,
                "must be between 0.2 and 50 m",
            ),
            (
                "refine.query_height_m",
                r.query_height_m.is_finite() && r.query_height_m >= 0.2 && r.query_height_m <= 50.0,
                "must be between 0.2 and 50 m",
            ),
            (
                "wifi.rssi_d0_dbm",
                w.rssi_d0_dbm.is_finite() && (-150.0..=30.0).contains(&w.rssi_d0_dbm),
                "must be between -150 and 30 dBm",
            ),
            (
                "wifi.eta",
                w.eta.is_finite() && w.eta > 0.0 && w.eta <= 10.0,
                "must be in (0, 10]",
            ),
            (
                "wifi.sigma_db",
                w.sigma_db.is_finite() && w.sigma_db > 0.0 && w.sigma_db <= 50.0,
                "must be in (0, 50] dB",
            ),
        ];
        let mut errors: Vec<FieldError> = checks
            .into_iter()
            .filter(|(_, ok, _)| !ok)
            .map(|(key, _, message)| FieldError {
                key: key.into(),
                message: message.into(),
            })
            .collect();
        for (bssid, m) in &w.per_ap {
            if !(m.rssi_d0_dbm.is_finite() && (-150.0..=30.0).contains(&m.rssi_d0_dbm)) {
                errors.push(FieldError {
                    key: format!("wifi.per_ap.{bssid}.rssi_d0_dbm"),
                    message: "must be between -150 and 30 dBm".into(),
                });
            }
            if !(m.eta.is_finite() && m.eta > 0.0 && m.eta <= 10.0) {
                errors.push(FieldError {
                    key: format!("wifi.per_ap.{bssid}.eta"),
                    message: "must be in (0, 10]".into(),
                });
            }
        }
        errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_file_takes_defaults() {
        let p = Params::parse(Path::new("p.json"), r#"{"mosaic": {"l_patch": 31}}"#).unwrap();
        assert_eq!(p.mosaic.l_patch, 31);
        assert_eq!(p.mosaic.resolution_m, 0.01);
        assert_eq!(p.refine, RefineParams::default());
    }

    #[test]
    fn unknown_key_and_range_errors_name_the_key() {
        let e = Params::parse(Path::new("p.json"), r#"{"mosaic": {"l_pach": 21}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `l_pach`"), "{e}");
        let e = Params::parse(Path::new("p.json"), r#"{"mosaic": {"l_patch": 14}}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "p.json: `mosaic.l_patch`: must be odd, 3 to 255");
        let e = Params::parse(Path::new("p.json"), r#"{"refine": {"threshold": 1.5}}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "p.json: `refine.threshold`: must be between 0 and 1");
        let e = Params::parse(Path::new("p.json"), r#"{"wifi": {"eta": -1}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`wifi.eta`"), "{e}");
        let e = Params::parse(Path::new("p.json"), r#"{"refine": {"score": "ssd"}}"#)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown variant `ssd`") && e.contains("paper_sad") && e.contains("zncc"),
            "{e}"
        );
    }

    #[test]
    fn a_list_or_a_wrong_type_is_an_error_naming_the_field() {
        let e = Params::parse(Path::new("p.json"), "[]")
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be a JSON object"), "{e}");
        let e = Params::parse(Path::new("p.json"), r#"{"refine": {"axial_m": "1"}}"#)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("p.json:1: `refine.axial_m`: invalid type"),
            "{e}"
        );
        // A byte-order mark is fine, as in CSV.
        assert!(Params::parse(Path::new("p.json"), "\u{feff}{}").is_ok());
    }

    #[test]
    fn named_values_round_trip_by_their_names() {
        for k in ScoreKind::ALL {
            let text = serde_json::to_string(&k).unwrap();
            assert_eq!(text, format!("\"{}\"", k.name()));
            assert_eq!(ScoreKind::from_name(k.name()), Some(k));
        }
        for k in ConfidenceKind::ALL {
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
            assert_eq!(ConfidenceKind::from_name(k.name()), Some(k));
        }
        assert_eq!(ScoreKind::from_name("ssd"), None);
    }

    #[test]
    fn form_fields_round_trip_and_report_every_wrong_field() {
        let base = Params::default();
        let mut fields = base.fields();
        assert_eq!(base.with_fields(&fields), Ok(base.clone()));
        let score = fields.iter().find(|f| f.key == "refine.score").unwrap();
        assert_eq!(score.text, "paper_sad");
        assert_eq!(score.choices, Some(&["paper_sad", "zncc"][..]));
        assert!(
            fields
                .iter()
                .any(|f| f.key == "mosaic.l_patch" && f.choices.is_none())
        );
        // Switches are fields too, `true` or `false`.
        let relief = fields.iter().find(|f| f.key == "relief.estimate").unwrap();
        assert_eq!(
            (relief.text.as_str(), relief.choices),
            ("false", Some(fields::SWITCH))
        );
        for f in fields.iter_mut() {
            match f.key.as_str() {
                "refine.score" => f.text = "zncc".into(),
                "mosaic.tau" => f.text = "12.5".into(),
                "relief.estimate" => f.text = "true".into(),
                _ => {}
            }
        }
        let p = base.with_fields(&fields).unwrap();
        assert_eq!((p.refine.score, p.mosaic.tau), (ScoreKind::Zncc, 12.5));
        assert!(p.relief.estimate);
        let mut maybe = base.fields();
        for f in maybe.iter_mut().filter(|f| f.key == "register.affine") {
            f.text = "maybe".into();
        }
        let errors = base.with_fields(&maybe).unwrap_err();
        assert_eq!(errors[0].key, "register.affine", "{errors:?}");
        for f in fields.iter_mut() {
            match f.key.as_str() {
                "mosaic.l_patch" => f.text = "14".into(),
                "refine.threshold" => f.text = "abc".into(),
                "refine.score" => f.text = "ssd".into(),
                _ => {}
            }
        }
        let errors = base.with_fields(&fields).unwrap_err();
        let keys: Vec<&str> = errors.iter().map(|e| e.key.as_str()).collect();
        assert_eq!(
            keys,
            ["refine.score", "refine.threshold", "mosaic.l_patch"],
            "{errors:?}"
        );
        assert_eq!(
            errors[2].to_string(),
            "`mosaic.l_patch`: must be odd, 3 to 255"
        );
    }

    #[test]
    fn spec_example_parses() {
        let text = r#"{
          "mosaic": {"resolution_m": 0.01, "l_patch": 15, "gamma_r": 2.0, "tau": 10.0},
          "refine": {"gamma_q": 2.0, "axial_m": 1.0, "traverse_m": 0.5,
                     "rot_rad": 0.0524, "rot_step_rad": 0.0087,
                     "score": "paper_sad", "confidence": "ratio",
                     "threshold": 0.1, "exclusion_m": 0.1, "min_overlap": 0.5},
          "wifi": {"rssi_d0_dbm": -40.0, "eta": 2.0, "sigma_db": 4.0}
        }"#;
        let p = Params::parse(Path::new("p"), text).unwrap();
        assert_eq!(p.mosaic.l_patch, 15);
        assert_eq!(
            (p.refine.confidence, p.refine.threshold),
            (ConfidenceKind::Ratio, 0.1)
        );
        assert_eq!(
            Params {
                mosaic: MosaicParams {
                    l_patch: 21,
                    ..p.mosaic.clone()
                },
                refine: RefineParams {
                    confidence: ConfidenceKind::Calibrated,
                    threshold: 0.9,
                    ..p.refine.clone()
                },
                ..p
            },
            Params::default()
        );
    }

    #[test]
    fn the_threshold_follows_the_confidence_a_file_or_an_editor_names() {
        let p = Params::default();
        assert_eq!(
            (p.refine.confidence, p.refine.threshold),
            (ConfidenceKind::Calibrated, 0.9)
        );
        let ratio =
            Params::parse(Path::new("p"), r#"{"refine": {"confidence": "ratio"}}"#).unwrap();
        assert_eq!(ratio.refine.threshold, 0.1);
        let given = Params::parse(
            Path::new("p"),
            r#"{"refine": {"confidence": "ratio", "threshold": 0.3}}"#,
        )
        .unwrap();
        assert_eq!(given.refine.threshold, 0.3);
        let other = Params::parse(Path::new("p"), r#"{"refine": {"axial_m": 2.0}}"#).unwrap();
        assert_eq!(other.refine.threshold, 0.9);
        // The editor: the confidence changed, its threshold left at its default.
        let mut fields = p.fields();
        for f in &mut fields {
            if f.key == "refine.confidence" {
                f.text = "ratio".into();
            }
        }
        assert_eq!(p.with_fields(&fields).unwrap().refine.threshold, 0.1);
        // A threshold the user set stays.
        for f in &mut fields {
            if f.key == "refine.threshold" {
                f.text = "0.95".into();
            }
        }
        let mut q = p.clone();
        q.refine.threshold = 0.95;
        assert_eq!(q.with_fields(&fields).unwrap().refine.threshold, 0.95);
    }
}
