//! `timtam bench register` and the registration `bench build --registration` runs:
//! frames rendered in memory registered to their next two from slipped seeds.

use anyhow::Result;
use std::sync::Arc;
use std::time::Instant;
use timtam_core::Pose2;

/// The registration a build with registration on runs over a straight drive of `n`
/// frames cycling through the rendered ones: each frame to its next two (the default
/// `register.neighbours`), seeded off the truth as slipping odometry would be (3 cm,
/// 0.3°), `from` frames in chunks of 32 with every frame of a chunk prepared once (a
/// build registers its pairs in one pass, each frame prepared on first use and let go
/// after its last pair: the chunks hold as few frames at once). Pairs across a cycle's end (where the rendered
/// images jump back) are left out. Returns the pairs and how many registered.
pub(super) fn register_sequence(
    camera: &timtam_core::camera::Camera,
    frames: &[Arc<timtam_core::imageio::GrayImage>],
    n: usize,
    spacing_m: f64,
    parallel: bool,
) -> (usize, usize) {
    use rayon::prelude::*;
    use timtam_core::preprocess::ProjectionTable;
    use timtam_core::register::{FrameMap, register};
    let params = timtam_core::params::Params::default();
    let table = ProjectionTable::new(camera, params.mosaic.resolution_m * 4.0);
    let m = frames.len().max(1);
    let truth = |j: usize| Pose2::new(3.0 + (j % m) as f64 * spacing_m, 0.2, 0.0);
    let (mut pairs, mut ok) = (0, 0);
    let froms: Vec<usize> = (0..n).collect();
    for chunk in froms.chunks(32) {
        let first = chunk[0];
        let last = (chunk[chunk.len() - 1] + 2).min(n.saturating_sub(1));
        let prepare = |i: usize| FrameMap::new(&frames[i % m], camera, &table, &params.mosaic, &[]);
        let maps: Vec<FrameMap> = if parallel {
            (first..=last).into_par_iter().map(prepare).collect()
        } else {
            (first..=last).map(prepare).collect()
        };
        let chunk_pairs: Vec<(usize, usize)> = chunk
            .iter()
            .flat_map(|&a| (1..=2).map(move |k| (a, a + k)))
            .filter(|&(a, b)| b < n && a % m + (b - a) < m)
            .collect();
        let one = |&(a, b): &(usize, usize)| {
            let slipped = Pose2::new(truth(b).x + 0.03, truth(b).y - 0.01, 0.005);
            let seed = truth(a).between(&slipped);
            register(
                &maps[a - first],
                &maps[b - first],
                &frames[b % m],
                camera,
                seed,
                &params,
            )
            .is_ok()
        };
        let registered: usize = if parallel {
            chunk_pairs.par_iter().filter(|p| one(p)).count()
        } else {
            chunk_pairs.iter().filter(|p| one(p)).count()
        };
        pairs += chunk_pairs.len();
        ok += registered;
    }
    (pairs, ok)
}

/// `timtam bench register`: each rendered frame registered to its next two, on one
/// thread and on all cores, with the error against the poses they were rendered at;
/// the times are the median of `rounds`.
pub fn register(
    frames: usize,
    spacing_m: f64,
    params: timtam_core::params::Params,
    lens: timtam_core::simulate::SimLens,
    rounds: usize,
) -> Result<()> {
    use rayon::prelude::*;
    use timtam_core::preprocess::ProjectionTable;
    use timtam_core::register::{FrameMap, register};
    eprintln!(
        "rendering {frames} 640x480 frames ({} lens)...",
        lens.name()
    );
    let config = timtam_core::simulate::SimConfig {
        seed: 7,
        lens,
        ..Default::default()
    };
    let (camera, images) =
        timtam_core::simulate::render_drift_frames_of(&config, frames, spacing_m, Vec::new());
    let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
    let truth = |i: usize| Pose2::new(3.0 + i as f64 * spacing_m, 0.2, 0.0);
    let pairs: Vec<(usize, usize)> = (0..frames)
        .flat_map(|a| (a + 1..(a + 3).min(frames)).map(move |b| (a, b)))
        .collect();
    // The guess is off as odometry with slip would be: 3 cm and 0.3 degrees. Each frame
    // is prepared once (as the build does) and registered to its next two from the
    // guesses' relative pose.
    let guess = |i: usize| {
        let t = truth(i);
        if i == 0 {
            t
        } else {
            Pose2::new(t.x + 0.03, t.y - 0.01, 0.005)
        }
    };
    let prepare = |i: usize| FrameMap::new(&images[i], &camera, &table, &params.mosaic, &[]);
    let one = |maps: &[FrameMap], &(a, b): &(usize, usize)| {
        let seed = guess(a).between(&guess(b));
        register(&maps[a], &maps[b], &images[b], &camera, seed, &params)
            .ok()
            .map(|r| {
                (
                    r.from_from_to.distance(&truth(a).between(&truth(b))),
                    r.searched,
                )
            })
    };
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (mut prepare_s, mut serial_s, mut parallel_s) = (Vec::new(), Vec::new(), Vec::new());
    let (mut serial, mut parallel) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let start = Instant::now();
        let maps: Vec<FrameMap> = (0..frames).map(prepare).collect();
        prepare_s.push(start.elapsed().as_secs_f64());
        serial = pairs
            .iter()
            .map(|p| one(&maps, p))
            .collect::<Vec<Option<(f64, bool)>>>();
        serial_s.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        let maps: Vec<FrameMap> = (0..frames).into_par_iter().map(prepare).collect();
        parallel = pairs
            .par_iter()
            .map(|p| one(&maps, p))
            .collect::<Vec<Option<(f64, bool)>>>();
        parallel_s.push(start.elapsed().as_secs_f64());
    }
    let (prepare_s, serial_s, parallel_s) =
        (median(prepare_s), median(serial_s), median(parallel_s));
    let errors: Vec<f64> = serial.iter().flatten().map(|e| e.0).collect();
    let searched = serial.iter().flatten().filter(|e| e.1).count();
    let stats = timtam_core::evaluate::Stats::of(&errors);
    println!(
        "{} pairs ({} registered, {searched} by the exhaustive search, {} agree between runs): {:.2} ms a pair on one thread ({:.2} of it preparing the frames), {:.2} ms on {} cores ({:.0} pairs/s); error {}",
        pairs.len(),
        errors.len(),
        serial.iter().zip(&parallel).filter(|(a, b)| a == b).count(),
        1e3 * serial_s / pairs.len() as f64,
        1e3 * prepare_s / pairs.len() as f64,
        1e3 * parallel_s / pairs.len() as f64,
        rayon::current_num_threads(),
        pairs.len() as f64 / parallel_s,
        timtam_core::evaluate::or_none_text(stats, |s| format!(
            "median {:.2} mm, p95 {:.2} mm",
            s.median * 1e3,
            s.p95 * 1e3
        ))
    );
    Ok(())
}
