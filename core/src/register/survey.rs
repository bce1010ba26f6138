//! Every candidate pair of a survey registered: in time order in one parallel pass, each
//! frame prepared once for all its pairs and let go after its last, and with a
//! [`RegistrationStore`] only the pairs whose inputs it does not remember (their keys:
//! [`super::store`]).

use super::pair::{FrameMap, no_match_in_vehicle, register};
use super::{Pair, Registration, RegistrationReport, RegistrationStore, Unregistered};
use super::{flat_field, store};
use crate::geometry::Pose2;
use crate::imageio::GrayImage;
use crate::params::Params;
use crate::preprocess::ProjectionTable;
use crate::survey::Survey;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The seed of a pair: `to`'s vehicle in `from`'s. For the next frames of one camera
/// it is odometry's relative pose (no anchor changes it); across passes, where
/// odometry has drifted, the guessed poses' relative pose, rounded to [`SEED_STEP_M`]
/// and [`SEED_STEP_RAD`] so that an anchor moved by millimetres leaves it, and the
/// registration remembered for it, as they were.
pub fn seed_of(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    p: &Pair,
) -> Option<Pose2> {
    let (a, b) = (survey.frames.get(p.from)?, survey.frames.get(p.to)?);
    if !p.loop_closure
        && let (Some(oa), Some(ob)) = (a.odom, b.odom)
    {
        return Some(oa.between(&ob));
    }
    let guess = |i: usize| world_from_vehicle_guess.get(i).copied().flatten();
    let s = guess(p.from)?.between(&guess(p.to)?);
    let round = |v: f64, step: f64| (v / step).round() * step;
    Some(Pose2::new(
        round(s.x, SEED_STEP_M),
        round(s.y, SEED_STEP_M),
        round(s.theta, SEED_STEP_RAD),
    ))
}

/// Steps a loop closure's seed is rounded to: far inside the search window.
pub const SEED_STEP_M: f64 = 0.01;
pub const SEED_STEP_RAD: f64 = 0.001;

/// The pairs in the order they are registered and reported: grouped by `from` frame,
/// those in time order.
fn in_registration_order(survey: &Survey, pairs: &[Pair]) -> Vec<(usize, Vec<Pair>)> {
    let mut by_from: Vec<(usize, Vec<Pair>)> = Vec::new();
    let mut index: HashMap<usize, usize> = HashMap::new();
    for p in pairs {
        let k = *index.entry(p.from).or_insert_with(|| {
            by_from.push((p.from, Vec::new()));
            by_from.len() - 1
        });
        by_from[k].1.push(*p);
    }
    by_from.sort_by(|a, b| {
        survey.frames[a.0]
            .time_s
            .total_cmp(&survey.frames[b.0].time_s)
    });
    by_from
}

/// Each pair's key in the store ([`store`]): `None` where an image cannot be read or
/// the pair has no seed (it is registered, and fails, afresh).
fn pair_keys(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
) -> Vec<Option<store::Key>> {
    let cameras = &survey.manifest.cameras;
    let flat_frames: Vec<Vec<usize>> = (0..cameras.len())
        .map(|c| {
            if params.register.flat_field {
                flat_field::frames_of_camera(survey, c)
            } else {
                Vec::new()
            }
        })
        .collect();
    let mut frames: Vec<usize> = pairs
        .iter()
        .flat_map(|p| [p.from, p.to])
        .chain(flat_frames.iter().flatten().copied())
        .collect();
    frames.sort_unstable();
    frames.dedup();
    let content: HashMap<usize, Option<store::Key>> = frames
        .par_iter()
        .map(|&i| {
            // The image decoded as it is hashed: the flat field and the
            // registrations that follow find it so.
            let hash = survey
                .frames
                .get(i)
                .and_then(|f| survey.decoded.content_hash(&survey.image_path(f)))
                .map(store::content_key);
            (i, hash)
        })
        .collect();
    let flat_keys: Vec<store::Key> = flat_frames
        .iter()
        .map(|picked| {
            let mut h = store::KeyHasher::new("flat field");
            for i in picked {
                match content.get(i).copied().flatten() {
                    Some(c) => h.part(&c),
                    None => h.part(b"unreadable"),
                };
            }
            h.finish()
        })
        .collect();
    let mut parameters = store::KeyHasher::new("parameters");
    parameters.part(
        format!(
            "{:?}\n{:?}\n{:?}",
            params.mosaic,
            params.register,
            super::pair::search_params(params)
        )
        .as_bytes(),
    );
    let parameters = parameters.finish();
    let frame_keys: HashMap<usize, store::Key> = frames
        .iter()
        .filter_map(|&i| {
            let f = survey.frames.get(i)?;
            let camera = cameras.get(f.camera)?;
            let mut h = store::KeyHasher::new("frame");
            h.part(&content.get(&i).copied().flatten()?)
                .part(format!("{camera:?}").as_bytes())
                .part(flat_keys.get(f.camera)?);
            if !survey.masks.is_empty()
                && let Some(pose) = world_from_vehicle_guess.get(i).copied().flatten()
            {
                let masks = no_match_in_vehicle(&survey.masks, f.level.as_deref(), &pose, camera);
                if !masks.is_empty() {
                    h.part(format!("{masks:?}").as_bytes());
                }
            }
            Some((i, h.finish()))
        })
        .collect();
    pairs
        .iter()
        .map(|p| {
            let seed = seed_of(survey, world_from_vehicle_guess, p)?;
            let mut h = store::KeyHasher::new("pair");
            h.part(&parameters)
                .part(frame_keys.get(&p.from)?)
                .part(frame_keys.get(&p.to)?)
                .pose(&seed);
            Some(h.finish())
        })
        .collect()
}

/// Registers every pair, in parallel, `from` frames in time order (each frame held
/// only while its pairs are registered); with a `store`, the pairs it remembers are taken
/// from it (and the ones registered added), with the report a fresh registration
/// gives, bit for bit. `progress(done, total)` is called as pairs finish.
pub fn register_pairs(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
    store: Option<&RegistrationStore>,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> RegistrationReport {
    let start = std::time::Instant::now();
    let ordered = in_registration_order(survey, pairs);
    let flat: Vec<Pair> = ordered
        .iter()
        .flat_map(|(_, ps)| ps.iter().copied())
        .collect();
    let keys = match store {
        Some(_) => pair_keys(survey, world_from_vehicle_guess, &flat, params),
        None => vec![None; flat.len()],
    };
    let mut outcomes: HashMap<(usize, usize), store::Outcome> = HashMap::new();
    if let Some(store) = store {
        for (p, key) in flat.iter().zip(&keys) {
            if let Some(o) = key.as_ref().and_then(|k| store.get(k)) {
                outcomes.insert((p.from, p.to), o);
            }
        }
    }
    let remembered = outcomes.len();
    let done = AtomicUsize::new(remembered);
    if remembered > 0 {
        progress(remembered, flat.len());
    }
    let missing: Vec<Pair> = flat
        .iter()
        .filter(|p| !outcomes.contains_key(&(p.from, p.to)))
        .copied()
        .collect();
    if !missing.is_empty() {
        let computed = register_afresh(
            survey,
            world_from_vehicle_guess,
            &missing,
            params,
            &|| progress(done.fetch_add(1, Ordering::Relaxed) + 1, flat.len()),
            cancel,
        );
        let key_of: HashMap<(usize, usize), store::Key> = flat
            .iter()
            .zip(&keys)
            .filter_map(|(p, k)| Some(((p.from, p.to), (*k)?)))
            .collect();
        for (p, outcome) in computed {
            // An unreadable image is not the registration's outcome: never remembered.
            if let (Some(store), Some(key)) = (store, key_of.get(&(p.from, p.to))) {
                store.insert(*key, outcome.clone());
            }
            outcomes.insert((p.from, p.to), outcome);
        }
    }
    let mut report = RegistrationReport::default();
    for p in &flat {
        match outcomes.remove(&(p.from, p.to)) {
            Some(Ok(r)) => report.edges.push(Registration {
                pair: *p,
                from_from_to: r.from_from_to,
                sigma_m: r.sigma_m,
                sigma_across_m: r.sigma_across_m,
                sigma_rad: r.sigma_rad,
                confidence: r.confidence,
                score: r.score,
                depth_step: r.depth_step,
            }),
            Some(Err(reason)) => report.failed.push(Unregistered { pair: *p, reason }),
            // Cancelled before it was registered.
            None => {}
        }
    }
    report.seconds = start.elapsed().as_secs_f64();
    report.remembered = remembered;
    report
}

/// Registers `pairs` (in registration order) in one parallel pass; `one_done` is called
/// as each finishes. Pairs a cancel stopped are left out.
fn register_afresh(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
    one_done: &(dyn Fn() + Sync),
    cancel: &AtomicBool,
) -> Vec<(Pair, store::Outcome)> {
    let tables: Vec<ProjectionTable> = survey
        .manifest
        .cameras
        .iter()
        .map(|c| ProjectionTable::new(c, params.mosaic.resolution_m * 4.0))
        .collect();
    let flats: Vec<Option<flat_field::FlatField>> = (0..survey.manifest.cameras.len())
        .map(|camera| {
            params
                .register
                .flat_field
                .then(|| {
                    flat_field::of_frames(survey, &flat_field::frames_of_camera(survey, camera))
                })
                .flatten()
        })
        .collect();
    let frames = FrameSlots::for_pairs(pairs);
    // A frame is prepared on first use, once for all the pairs it is in, and let go
    // after its last: only the frames of the pairs in flight are held.
    let prepare = |i: usize| -> Option<Prepared> {
        let frame = survey.frames.get(i)?;
        let image = survey.frame_image(frame).ok()?;
        let image = match flats.get(frame.camera).and_then(|f| f.as_ref()) {
            Some(f) => Arc::new(f.flattened(&image)),
            None => image,
        };
        let camera = survey.manifest.cameras.get(frame.camera)?;
        let no_match = match world_from_vehicle_guess.get(i).copied().flatten() {
            Some(pose) if !survey.masks.is_empty() => {
                no_match_in_vehicle(&survey.masks, frame.level.as_deref(), &pose, camera)
            }
            _ => Vec::new(),
        };
        let map = FrameMap::new(
            &image,
            camera,
            tables.get(frame.camera)?,
            &params.mosaic,
            &no_match,
        );
        Some(Prepared { map, image })
    };
    pairs
        .par_iter()
        .filter_map(|p| {
            if cancel.load(Ordering::Relaxed) {
                return None;
            }
            let (from, to) = (frames.get(p.from, &prepare), frames.get(p.to, &prepare));
            let out = match (
                &from,
                &to,
                survey
                    .frames
                    .get(p.to)
                    .and_then(|f| survey.manifest.cameras.get(f.camera)),
                seed_of(survey, world_from_vehicle_guess, p),
            ) {
                (Some(from), Some(to), Some(camera), Some(seed)) => {
                    register(&from.map, &to.map, &to.image, camera, seed, params)
                }
                _ => Err("its image cannot be read".into()),
            };
            frames.release(p.from);
            frames.release(p.to);
            one_done();
            Some((*p, out))
        })
        .collect()
}

/// A frame ready for its pairs: its map, and its image (flat field divided out) for the
/// exhaustive search of the fallback.
struct Prepared {
    map: FrameMap,
    image: Arc<GrayImage>,
}

/// Each frame of a set of pairs, prepared on first use and let go after the last pair
/// that uses it.
struct FrameSlots {
    slots: HashMap<usize, FrameSlot>,
}

struct FrameSlot {
    /// `None` before it is prepared and after it is let go; `Some(None)` where it could
    /// not be prepared.
    prepared: std::sync::Mutex<Option<Option<Arc<Prepared>>>>,
    /// The pairs still to use it.
    uses_left: AtomicUsize,
}

impl FrameSlots {
    fn for_pairs(pairs: &[Pair]) -> FrameSlots {
        let mut uses: HashMap<usize, usize> = HashMap::new();
        for p in pairs {
            *uses.entry(p.from).or_default() += 1;
            *uses.entry(p.to).or_default() += 1;
        }
        let slots = uses
            .into_iter()
            .map(|(i, n)| {
                let slot = FrameSlot {
                    prepared: std::sync::Mutex::new(None),
                    uses_left: AtomicUsize::new(n),
                };
                (i, slot)
            })
            .collect();
        FrameSlots { slots }
    }

    /// Frame `i`, prepared by `prepare` if no pair has yet; `None` where it cannot be.
    fn get(
        &self,
        i: usize,
        prepare: &(dyn Fn(usize) -> Option<Prepared> + Sync),
    ) -> Option<Arc<Prepared>> {
        let slot = self.slots.get(&i)?;
        // A poisoned lock (a panic while preparing) leaves the frame unprepared.
        let mut prepared = slot.prepared.lock().ok()?;
        prepared
            .get_or_insert_with(|| prepare(i).map(Arc::new))
            .clone()
    }

    /// One pair is done with frame `i`: after the last, the frame is let go.
    fn release(&self, i: usize) {
        if let Some(slot) = self.slots.get(&i)
            && slot.uses_left.fetch_sub(1, Ordering::AcqRel) == 1
            && let Ok(mut prepared) = slot.prepared.lock()
        {
            *prepared = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::candidate_pairs;
    use super::*;

    /// The sample copied where its images can be changed, with its guessed poses and a
    /// few of its candidate pairs: six of the next frames, and two seeded as loop
    /// closures are (the sample drives no loop).
    fn sample_pairs() -> (tempfile::TempDir, Survey, Vec<Option<Pose2>>, Vec<Pair>) {
        let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey");
        let dir = tempfile::tempdir().unwrap();
        for sub in ["", "images"] {
            std::fs::create_dir_all(dir.path().join(sub)).unwrap();
            for entry in std::fs::read_dir(from.join(sub)).unwrap().flatten() {
                if entry.path().is_file() {
                    std::fs::copy(entry.path(), dir.path().join(sub).join(entry.file_name()))
                        .unwrap();
                }
            }
        }
        let survey = Survey::load(dir.path()).unwrap();
        let guess = crate::anchors::solve_reference_poses(
            &survey.frames,
            &survey.all_anchors(),
            &Default::default(),
        )
        .world_from_vehicle;
        let all = candidate_pairs(&survey, &guess, &Default::default());
        let mut pairs: Vec<Pair> = all.iter().take(6).copied().collect();
        pairs.extend(all.iter().skip(20).step_by(2).take(2).map(|p| Pair {
            loop_closure: true,
            ..*p
        }));
        assert_eq!(pairs.len(), 8);
        (dir, survey, guess, pairs)
    }

    #[test]
    fn only_the_pairs_whose_inputs_changed_are_registered_again() {
        let (dir, mut survey, guess, pairs) = sample_pairs();
        let params = Params::default();
        let store = RegistrationStore::new();
        let cancel = AtomicBool::new(false);
        // How many pairs each call registers (not taken from the store).
        let register = |survey: &Survey, guess: &[Option<Pose2>], params: &Params| {
            let before = store.misses();
            let report = register_pairs(
                survey,
                guess,
                &pairs,
                params,
                Some(&store),
                &|_, _| {},
                &cancel,
            );
            (store.misses() - before, report)
        };
        let edges = |r: &RegistrationReport| format!("{:?} {:?}", r.edges, r.failed);
        let (computed, fresh) = register(&survey, &guess, &params);
        assert_eq!((computed, fresh.remembered), (8, 0));
        assert!(fresh.edges.len() >= 6, "{:?}", fresh.failed);
        // Unchanged: every pair remembered, the report bit for bit the fresh one's, in
        // the same order.
        let (computed, again) = register(&survey, &guess, &params);
        assert_eq!((computed, again.remembered), (0, 8));
        assert_eq!(edges(&again), edges(&fresh));
        let without = register_pairs(&survey, &guess, &pairs, &params, None, &|_, _| {}, &cancel);
        assert_eq!(edges(&without), edges(&fresh));
        // An anchor moved by 2 mm (every guessed pose moves): the next frames are seeded
        // by odometry and the loop closures by rounded guesses, so nothing is
        // registered again.
        let mut anchors = survey.all_anchors();
        anchors[0].pose.x += 0.002;
        let moved =
            crate::anchors::solve_reference_poses(&survey.frames, &anchors, &Default::default())
                .world_from_vehicle;
        assert_ne!(moved, guess);
        assert_eq!(register(&survey, &moved, &params).0, 0);
        // A parameter changed: every pair again.
        let mut other = params.clone();
        other.register.affine = !other.register.affine;
        assert_eq!(register(&survey, &guess, &other).0, 8);
        // An image changed on disk under the same name: its pairs only.
        let changed = pairs[0].to;
        let image = dir.path().join(&survey.frames[changed].image);
        let mut bytes = std::fs::read(&image).unwrap();
        let last = bytes.len() - 3;
        bytes[last] ^= 1;
        std::fs::write(&image, bytes).unwrap();
        let with_it = pairs
            .iter()
            .filter(|p| p.from == changed || p.to == changed)
            .count();
        assert!(with_it >= 2);
        assert_eq!(register(&survey, &guess, &params).0, with_it);
        // A no-match mask over one frame's footprint: that frame's pairs only.
        let masked = pairs[4].from;
        let at = guess[masked].unwrap();
        let ring = vec![
            [at.x - 0.2, at.y - 0.2],
            [at.x + 0.2, at.y - 0.2],
            [at.x + 0.2, at.y + 0.2],
            [at.x - 0.2, at.y + 0.2],
            [at.x - 0.2, at.y - 0.2],
        ];
        survey.data.masks.push(crate::survey::Mask {
            kind: crate::survey::MaskKind::NoMatch,
            level: None,
            rings: vec![ring],
        });
        let camera = &survey.manifest.cameras[0];
        let near_it = |i: usize| {
            !no_match_in_vehicle(&survey.masks, None, &guess[i].unwrap(), camera).is_empty()
        };
        assert!(near_it(masked));
        let expected = pairs
            .iter()
            .filter(|p| near_it(p.from) || near_it(p.to))
            .count();
        assert!((2..8).contains(&expected), "{expected}");
        assert_eq!(register(&survey, &guess, &params).0, expected);
        // The camera changed: every pair of it (the sample has one).
        survey.data.manifest.cameras[0].ceiling_distance_m += 0.01;
        assert_eq!(register(&survey, &guess, &params).0, 8);
    }
}
