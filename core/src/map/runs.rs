//! The runs and changes a map of several runs records in `map.json` (spec §4.7): what
//! became of each run and where a run saw the ceiling differently. `runs` computes
//! them; they live here, with the manifest that holds them.

/// Anchors by source (spec 5: `{manual, marker, automatic}`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AnchorCounts {
    pub manual: usize,
    pub marker: usize,
    pub automatic: usize,
}

/// `map.json`'s `runs` entry of a run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunEntry {
    pub survey: String,
    pub name: String,
    pub frames_used: usize,
    pub anchors: AnchorCounts,
    pub registered: bool,
    pub placed: bool,
    pub new_area_m2: f64,
    pub overlap_m2: f64,
    pub message: String,
    /// Frames refined against the map, confident, left out as inconsistent; frames a
    /// second (where registered).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub registration: Option<RegistrationCounts>,
}

/// A registration in numbers.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegistrationCounts {
    pub tried: usize,
    pub confident: usize,
    pub inconsistent: usize,
    pub frames_per_s: f64,
}

/// One change: where a run saw the ceiling differently from the map before it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Change {
    pub level: Option<String>,
    /// Index of the run in the build's `runs`.
    pub run: usize,
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
    pub area_m2: f64,
    /// Of the pixels both saw there, the fraction that conflict.
    pub conflict: f64,
}

impl Change {
    /// The centre of its box, world metres.
    pub fn centre(&self) -> [f64; 2] {
        [
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        ]
    }
}
