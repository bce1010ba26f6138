//! What a map was built from, recorded in `map.json` (`provenance`): timtam's version,
//! each survey's folder with a SHA-256 of the files that decide the map
//! (`frames.csv`, `anchors.csv`, `exclusions.csv`, `masks.geojson`, and `control.csv`,
//! which fixes the map's grid), and a digest of
//! the anchors, exclusions and masks the build actually used (a studio's edits may
//! differ from the files). [`check`] says whether the surveys on disk still match.

use crate::survey::Survey;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::Path;

/// The survey files whose content decides the map.
pub const HASHED_FILES: [&str; 5] = [
    "frames.csv",
    "anchors.csv",
    "exclusions.csv",
    "masks.geojson",
    "control.csv",
];

/// `map.json`'s `provenance`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    pub timtam_version: String,
    pub surveys: Vec<SurveySource>,
    /// The curation the build used (from the files, or a studio's edits).
    pub used: UsedEdits,
}

/// One survey: its folder (absolute where it could be resolved) and the SHA-256 (hex) of each of [`HASHED_FILES`],
/// `null` where the survey has no such file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurveySource {
    pub path: String,
    pub files: BTreeMap<String, Option<String>>,
}

/// How many anchors, exclusions and masks the build used, and a SHA-256 of them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UsedEdits {
    pub anchors: usize,
    pub exclusions: usize,
    pub masks: usize,
    pub sha256: String,
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn hash_files(root: &Path) -> BTreeMap<String, Option<String>> {
    HASHED_FILES
        .iter()
        .map(|name| {
            let hash = std::fs::read(root.join(name)).ok().map(|b| sha256_hex(&b));
            (name.to_string(), hash)
        })
        .collect()
}

/// The provenance of a build of `survey` (with the anchors it was given).
pub fn of(survey: &Survey, anchors: &[crate::survey::Anchor]) -> Provenance {
    let edits = serde_json::json!({
        "anchors": anchors,
        "exclusions": survey.exclusions,
        "masks": survey.masks,
    });
    Provenance {
        timtam_version: env!("CARGO_PKG_VERSION").to_string(),
        surveys: vec![SurveySource {
            // Absolute, so that `check` finds it from anywhere.
            path: std::fs::canonicalize(&survey.root)
                .unwrap_or_else(|_| survey.root.clone())
                .display()
                .to_string(),
            files: hash_files(&survey.root),
        }],
        used: UsedEdits {
            anchors: anchors.len(),
            exclusions: survey.exclusions.len(),
            masks: survey.masks.len(),
            sha256: sha256_hex(edits.to_string().as_bytes()),
        },
    }
}

/// The provenance of a map of several runs: every survey, and the curation of all.
pub fn of_runs(runs: &[(&Survey, &[crate::survey::Anchor])]) -> Provenance {
    let parts: Vec<Provenance> = runs.iter().map(|(s, a)| of(s, a)).collect();
    let digest: Vec<&str> = parts.iter().map(|p| p.used.sha256.as_str()).collect();
    Provenance {
        timtam_version: env!("CARGO_PKG_VERSION").to_string(),
        surveys: parts.iter().flat_map(|p| p.surveys.clone()).collect(),
        used: UsedEdits {
            anchors: parts.iter().map(|p| p.used.anchors).sum(),
            exclusions: parts.iter().map(|p| p.used.exclusions).sum(),
            masks: parts.iter().map(|p| p.used.masks).sum(),
            sha256: sha256_hex(digest.join(",").as_bytes()),
        },
    }
}

/// How a survey on disk compares with what a map was built from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SurveyState {
    /// Every hashed file is as it was.
    Unchanged,
    /// These files differ (or appeared, or went).
    Changed(Vec<String>),
    /// The folder is not there (moved, or on another machine).
    Missing,
}

/// Each recorded survey's state on disk now; relative paths are taken from `base`
/// (the folder the map was built from is unknown, so the map folder's parent is a
/// good guess for a moved pair).
pub fn check(provenance: &Provenance, base: &Path) -> Vec<(String, SurveyState)> {
    provenance
        .surveys
        .iter()
        .map(|s| {
            let path = Path::new(&s.path);
            let root = if path.is_absolute() {
                path.to_path_buf()
            } else {
                base.join(path)
            };
            let state = if !root.join("frames.csv").exists() {
                SurveyState::Missing
            } else {
                let now = hash_files(&root);
                let changed: Vec<String> = s
                    .files
                    .iter()
                    .filter(|(name, hash)| now.get(*name) != Some(hash))
                    .map(|(name, _)| name.clone())
                    .collect();
                if changed.is_empty() {
                    SurveyState::Unchanged
                } else {
                    SurveyState::Changed(changed)
                }
            };
            (s.path.clone(), state)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_is_the_standard_one() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
