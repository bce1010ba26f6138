//! Registrations remembered between pose solves of one survey: a re-solve whose
//! registration inputs are all unchanged (an edge review, or any edit that leaves
//! the images and the guessed poses as they were) takes the last report instead of
//! registering every pair again. The inputs are keyed by content: each image's SHA-256,
//! the cameras, the pairs, the guessed poses their seeds come from, the masks and every
//! parameter, so the report is the one a fresh registration gives, bit for bit.

use super::{Pair, RegistrationReport, register_pairs};
use crate::geometry::Pose2;
use crate::params::Params;
use crate::survey::Survey;
use sha2::{Digest, Sha256};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The last registration of a session and what it was computed from.
#[derive(Debug, Default)]
pub struct RegistrationMemo {
    last: Mutex<Option<([u8; 32], RegistrationReport)>>,
    hits: AtomicUsize,
}

impl RegistrationMemo {
    /// An empty memo.
    pub fn new() -> Self {
        Self::default()
    }

    /// How many registrations were taken from the memo instead of computed.
    pub fn hits(&self) -> usize {
        self.hits.load(Ordering::Relaxed)
    }

    /// [`register_pairs`], or the last report where its inputs are the same. A cancelled
    /// registration is not remembered; where an image cannot be read the pairs are
    /// registered (and report it) without the memo.
    pub fn register_pairs(
        &self,
        survey: &Survey,
        world_from_vehicle_guess: &[Option<Pose2>],
        pairs: &[Pair],
        params: &Params,
        progress: &(dyn Fn(usize, usize) + Sync),
        cancel: &AtomicBool,
    ) -> RegistrationReport {
        let key = inputs_key(survey, world_from_vehicle_guess, pairs, params);
        if let Some(key) = key
            && let Ok(last) = self.last.lock()
            && let Some((last_key, report)) = last.as_ref()
            && *last_key == key
        {
            self.hits.fetch_add(1, Ordering::Relaxed);
            progress(pairs.len(), pairs.len());
            return report.clone();
        }
        let report = register_pairs(
            survey,
            world_from_vehicle_guess,
            pairs,
            params,
            progress,
            cancel,
        );
        if let Some(key) = key
            && !cancel.load(Ordering::Relaxed)
            && let Ok(mut last) = self.last.lock()
        {
            *last = Some((key, report.clone()));
        }
        report
    }
}

/// The SHA-256 of everything a registration of `pairs` reads; `None` where an image
/// cannot be read.
fn inputs_key(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
) -> Option<[u8; 32]> {
    let mut hash = Sha256::new();
    // Every parameter (more than registration reads: a change anywhere only costs a
    // registration), the cameras and the masks, in their debug form (every field).
    hash.update(format!("{params:?}\n{:?}\n", survey.manifest.cameras));
    hash.update(format!("{:?}\n", survey.masks));
    let mut frames: Vec<usize> = pairs.iter().flat_map(|p| [p.from, p.to]).collect();
    frames.sort_unstable();
    frames.dedup();
    for &i in &frames {
        let frame = survey.frames.get(i)?;
        let guess = world_from_vehicle_guess.get(i).copied().flatten();
        hash.update(format!(
            "{i} {} {} {:?} {:?}\n",
            frame.frame_id,
            frame.camera,
            frame.level,
            guess.map(|p| [p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()])
        ));
        hash.update(Sha256::digest(
            std::fs::read(survey.image_path(frame)).ok()?,
        ));
    }
    for p in pairs {
        hash.update(format!("{} {} {}\n", p.from, p.to, p.loop_closure));
    }
    Some(hash.finalize().into())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sample copied where its images can be changed, with its guessed poses and
    /// a few of its candidate pairs.
    fn sample_pairs() -> (tempfile::TempDir, Survey, Vec<Option<Pose2>>, Vec<Pair>) {
        let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey");
        let dir = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(&from).unwrap().flatten() {
            if entry.path().is_file() {
                std::fs::copy(entry.path(), dir.path().join(entry.file_name())).unwrap();
            }
        }
        std::fs::create_dir_all(dir.path().join("images")).unwrap();
        for entry in std::fs::read_dir(from.join("images")).unwrap().flatten() {
            std::fs::copy(
                entry.path(),
                dir.path().join("images").join(entry.file_name()),
            )
            .unwrap();
        }
        let survey = Survey::load(dir.path()).unwrap();
        let guess = crate::anchors::solve_reference_poses(
            &survey.frames,
            &survey.all_anchors(),
            &Default::default(),
        )
        .world_from_vehicle;
        let pairs: Vec<Pair> = super::super::candidate_pairs(&survey, &guess, &Default::default())
            .into_iter()
            .take(6)
            .collect();
        assert_eq!(pairs.len(), 6);
        (dir, survey, guess, pairs)
    }

    fn edges(report: &RegistrationReport) -> Vec<String> {
        report.edges.iter().map(|e| format!("{e:?}")).collect()
    }

    #[test]
    fn unchanged_inputs_take_the_last_report_and_any_change_registers_again() {
        let (dir, survey, guess, pairs) = sample_pairs();
        let params = Params::default();
        let memo = RegistrationMemo::new();
        let cancel = AtomicBool::new(false);
        let register = |survey: &Survey, guess: &[Option<Pose2>], params: &Params| {
            memo.register_pairs(survey, guess, &pairs, params, &|_, _| {}, &cancel)
        };
        let fresh = register(&survey, &guess, &params);
        assert!(!fresh.edges.is_empty());
        assert_eq!(memo.hits(), 0);
        // The same inputs: the same edges, bit for bit, without registering.
        let again = register(&survey, &guess, &params);
        assert_eq!((memo.hits(), edges(&again)), (1, edges(&fresh)));
        // A parameter changed: registered again.
        let mut other = params.clone();
        other.register.affine = !other.register.affine;
        register(&survey, &guess, &other);
        assert_eq!(memo.hits(), 1);
        // A guessed pose changed (its pairs' seeds): registered again.
        let mut moved = guess.clone();
        if let Some(Some(p)) = moved.get_mut(pairs[0].to) {
            p.x += 0.01;
        }
        register(&survey, &guess, &params);
        register(&survey, &moved, &params);
        assert_eq!(memo.hits(), 1);
        // An image changed on disk under the same name: registered again.
        register(&survey, &guess, &params);
        register(&survey, &guess, &params);
        assert_eq!(memo.hits(), 2);
        let frame = &survey.frames[pairs[0].to];
        let image = dir.path().join(&frame.image);
        let mut bytes = std::fs::read(&image).unwrap();
        let last = bytes.len() - 3;
        bytes[last] ^= 1;
        std::fs::write(&image, bytes).unwrap();
        register(&survey, &guess, &params);
        assert_eq!(memo.hits(), 2);
        // A cancelled registration is not remembered.
        let cancelled = AtomicBool::new(true);
        let memo = RegistrationMemo::new();
        memo.register_pairs(&survey, &guess, &pairs, &params, &|_, _| {}, &cancelled);
        memo.register_pairs(&survey, &guess, &pairs, &params, &|_, _| {}, &cancel);
        assert_eq!(memo.hits(), 0);
    }
}
