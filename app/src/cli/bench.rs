//! `timtam bench`: measured throughput of the pipelines, on frames rendered in memory so
//! that disk speed does not enter the figure (the end-to-end figure with decoding is
//! reported beside it).

use anyhow::{Context, Result};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use timtam_core::Pose2;
use timtam_core::mosaic::{BuildOptions, FrameJob, build_from_jobs};
use timtam_core::params::MosaicParams;

/// Options of `timtam bench build`.
pub struct BuildBench {
    pub lengths_m: Vec<f64>,
    pub spacing_m: f64,
    pub max_resident_tiles: Option<usize>,
    pub serial: bool,
    pub distinct_frames: usize,
    /// Search the frames for survey marks before the mosaic, as a build with
    /// `markers.csv` does.
    pub markers: bool,
    /// Register each frame to its next two first, as a build with registration on does.
    pub registration: bool,
    pub json: Option<std::path::PathBuf>,
}

/// Peak resident memory of this process, in MiB, since the last reset.
pub(super) fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn reset_peak_rss() {
    // Linux: writing 5 to clear_refs resets the peak resident set size.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

pub fn build(opts: &BuildBench) -> Result<()> {
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    eprintln!(
        "rendering {} distinct 640x480 frames...",
        opts.distinct_frames
    );
    let (camera, frames) =
        timtam_core::simulate::render_drift_frames(7, opts.distinct_frames, opts.spacing_m);
    let frames: Vec<Arc<timtam_core::imageio::GrayImage>> =
        frames.into_iter().map(Arc::new).collect();
    let mut params = MosaicParams::default();
    if let Some(n) = opts.max_resident_tiles {
        params.max_resident_tiles = n;
    }
    let mut rows = Vec::new();
    // The simulator's survey marks: the search's first pass depends on their size.
    let tag_size_m = 0.25;
    println!(
        "{:>9} {:>7} {:>9} {:>10} {:>12} {:>10} {:>9} {:>8}{}",
        "length_m",
        "frames",
        "build_s",
        "frames/s",
        "ms/frame",
        "peak_MiB",
        "tiles",
        "spilled",
        if opts.markers {
            format!(" {:>9} {:>9} {:>9}", "searched", "search_s", "mosaic_s")
        } else {
            String::new()
        },
    );
    if opts.registration {
        println!(
            "  (build_s includes the registration of every frame to its next two: pairs, registered, register_s)"
        );
    }
    for &length in &opts.lengths_m {
        let n = (length / opts.spacing_m).round() as usize;
        // A straight tunnel with a gentle weave; frames cycle through the rendered set.
        let jobs: Vec<FrameJob> = (0..n)
            .map(|i| {
                let s = i as f64 * opts.spacing_m;
                FrameJob {
                    frame_index: i,
                    frame_id: format!("b{i}"),
                    camera: 0,
                    level: 0,
                    world_from_camera: Pose2::new(
                        s,
                        0.3 * (s / 40.0).sin(),
                        0.02 * (s / 25.0).sin(),
                    ),
                }
            })
            .collect();
        let load = |job: &FrameJob| Ok(frames[job.frame_index % frames.len()].clone());
        let options = BuildOptions {
            parallel: !opts.serial,
            ..BuildOptions::new(params.clone())
        };
        reset_peak_rss();
        let start = Instant::now();
        let searched = if opts.markers {
            search_for_markers(&camera, tag_size_m, &jobs, &frames, !opts.serial)
        } else {
            0
        };
        let search_s = start.elapsed().as_secs_f64();
        let registered = if opts.registration {
            Some(register_sequence(
                &camera,
                &frames,
                n,
                opts.spacing_m,
                !opts.serial,
            ))
        } else {
            None
        };
        let register_s = start.elapsed().as_secs_f64() - search_s;
        let built = build_from_jobs(
            std::slice::from_ref(&camera),
            vec![None],
            &jobs,
            &load,
            &options,
            &mut |_| {},
            &AtomicBool::new(false),
        )
        .context("benchmark build")?;
        let secs = start.elapsed().as_secs_f64();
        let peak = peak_rss_mib().unwrap_or(f64::NAN);
        let level = &built.levels[0];
        let tiles = level.tiles.keys().len();
        let spilled = level.tiles.spilled_count();
        let fps = n as f64 / secs;
        println!(
            "{length:>9.0} {n:>7} {secs:>9.3} {fps:>10.0} {:>12.3} {peak:>10.0} {tiles:>9} {spilled:>8}{}",
            1000.0 * secs / n as f64,
            if opts.markers {
                format!(" {searched:>9} {search_s:>9.3} {:>9.3}", secs - search_s)
            } else {
                String::new()
            }
        );
        if let Some((pairs, ok)) = registered {
            println!("  {pairs} pairs, {ok} registered, register_s {register_s:.3}");
        }
        let mut row = serde_json::json!({
            "length_m": length, "frames": n, "build_s": secs, "frames_per_s": fps,
            "ms_per_frame": 1000.0 * secs / n as f64, "peak_rss_mib": peak, "tiles": tiles, "spilled_tiles": spilled,
        });
        if opts.markers {
            row["frames_searched"] = searched.into();
            row["search_s"] = search_s.into();
            row["mosaic_s"] = (secs - search_s).into();
        }
        if let Some((pairs, ok)) = registered {
            row["pairs"] = pairs.into();
            row["registered"] = ok.into();
            row["register_s"] = register_s.into();
        }
        rows.push(row);
    }
    println!(
        "cores: {cores}, parallel: {}, frame 640x480, resolution 0.01 m/px, l_patch {}",
        !opts.serial, params.l_patch
    );
    if let Some(path) = &opts.json {
        let doc = serde_json::json!({"bench": "build", "cores": cores, "parallel": !opts.serial, "runs": rows});
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The registration a build with registration on runs over a straight drive of `n`
/// frames cycling through the rendered ones: each frame to its next two (the default
/// `register.neighbours`), seeded off the truth as slipping odometry would be (3 cm,
/// 0.3°), `from` frames in chunks of 32 with every frame of a chunk prepared once, as
/// `register::register_pairs` does. Pairs across a cycle's end (where the rendered
/// images jump back) are left out. Returns the pairs and how many registered.
fn register_sequence(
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

/// The marker search's first pass over the benchmark's frames (which show no tag): the
/// frames it picks, searched in parallel as `markers::detect_in_survey` searches them.
/// Returns how many were searched.
fn search_for_markers(
    camera: &timtam_core::camera::Camera,
    tag_size_m: f64,
    jobs: &[FrameJob],
    frames: &[Arc<timtam_core::imageio::GrayImage>],
    parallel: bool,
) -> usize {
    use rayon::prelude::*;
    use timtam_core::markers::{DetectorSettings, detect, first_pass_of_sequence};
    let odom_from_camera: Vec<Option<Pose2>> =
        jobs.iter().map(|j| Some(j.world_from_camera)).collect();
    let picked: Vec<usize> = first_pass_of_sequence(camera, tag_size_m, &odom_from_camera)
        .iter()
        .enumerate()
        .filter_map(|(k, &take)| take.then_some(k))
        .collect();
    // As the survey's first pass searches: components that enclose a light region only.
    let settings = DetectorSettings {
        enclosing_only: true,
        ..DetectorSettings::for_camera(camera, (tag_size_m, tag_size_m))
    };
    let search = |&k: &usize| detect(&frames[k % frames.len()], camera, &settings).len();
    let found: usize = if parallel {
        picked.par_iter().map(search).sum()
    } else {
        picked.iter().map(search).sum()
    };
    std::hint::black_box(found);
    picked.len()
}

/// `timtam bench poses`: the anchor adjustment on a long drifting odometry chain.
pub fn poses(frames: usize, anchor_every: usize) -> Result<()> {
    use timtam_core::anchors::{AdjustmentNoise, solve_reference_poses_with};
    use timtam_core::register::{Pair, Registration};
    use timtam_core::survey::{Anchor, AnchorPose, Frame};
    let mut truth = vec![Pose2::new(0.0, 0.0, 0.0)];
    let mut odom = vec![Pose2::IDENTITY];
    for k in 1..frames {
        let step = Pose2::new(0.5, 0.0, 0.004 * ((k as f64) / 40.0).sin());
        truth.push(truth[k - 1] * step);
        odom.push(odom[k - 1] * Pose2::new(0.5 * 1.01, 0.001, step.theta + 0.0002));
    }
    let list: Vec<Frame> = odom
        .iter()
        .enumerate()
        .map(|(i, o)| Frame::odometry_only(format!("f{i}"), i as f64, *o))
        .collect();
    let anchors: Vec<Anchor> = (0..frames)
        .step_by(anchor_every.max(1))
        .chain(std::iter::once(frames - 1))
        .map(|i| Anchor {
            sigma: None,
            frame_id: format!("f{i}"),
            pose: AnchorPose {
                x: truth[i].x,
                y: truth[i].y,
                theta: (i % 2 == 0).then_some(truth[i].theta),
            },
        })
        .collect();
    // Registrations of each frame with its next two, from the truth with 0.5 mm noise.
    let mut rng = timtam_core::rng::Rng::new(9);
    let registrations: Vec<Registration> = (0..frames)
        .flat_map(|a| (a + 1..(a + 3).min(frames)).map(move |b| (a, b)))
        .map(|(a, b)| {
            let z = truth[a].between(&truth[b]);
            Registration {
                pair: Pair {
                    from: a,
                    to: b,
                    loop_closure: false,
                },
                from_from_to: Pose2::new(z.x + rng.gauss(0.0005), z.y + rng.gauss(0.0005), z.theta),
                sigma_m: 0.003,
                sigma_across_m: 0.003,
                sigma_rad: 0.003,
                confidence: 0.5,
                score: 10.0,
                depth_step: None,
            }
        })
        .collect();
    let plain = AdjustmentNoise {
        odometry_calibration: None,
        ..AdjustmentNoise::default()
    };
    for (label, edges, noise) in [
        ("odometry and anchors", &[][..], plain),
        ("with registrations", &registrations[..], plain),
        (
            "odometry and anchors, odometry calibrated",
            &[][..],
            AdjustmentNoise::default(),
        ),
        (
            "with registrations, odometry calibrated",
            &registrations[..],
            AdjustmentNoise::default(),
        ),
    ] {
        let start = Instant::now();
        let solved = solve_reference_poses_with(&list, &anchors, &noise, edges);
        let secs = start.elapsed().as_secs_f64();
        let rms = (solved
            .world_from_vehicle
            .iter()
            .zip(&truth)
            .map(|(p, t)| p.map(|p| p.distance(t).powi(2)).unwrap_or(0.0))
            .sum::<f64>()
            / frames as f64)
            .sqrt();
        let method = match solved.alignment {
            timtam_core::anchors::Alignment::LeastSquares { iterations, .. } => {
                format!("least squares, {iterations} iterations")
            }
            timtam_core::anchors::Alignment::Rigid => "rigid".into(),
            timtam_core::anchors::Alignment::Odometry => "odometry".into(),
        };
        println!(
            "{frames} frames, {} anchors, {} edges ({label}): solved in {:.1} ms ({method}), RMS error {:.4} m",
            anchors.len(),
            solved.edges.len(),
            secs * 1e3,
            rms
        );
    }
    Ok(())
}

/// `timtam bench markers`: detection time per frame without and with tags in view, for
/// the whole search and the first pass's quick one.
pub fn markers(frames: usize) -> Result<()> {
    use rayon::prelude::*;
    use timtam_core::markers::{DetectorSettings, detect};
    use timtam_core::simulate::markers::PaintedTag;
    // Every frame over the rendered drift's rock (it is 60 m long), however many.
    let spacing_m = (54.0 / frames.max(1) as f64).min(0.5);
    eprintln!("rendering {frames} 640x480 frames without and {frames} with a tag...");
    let (camera, plain) = timtam_core::simulate::render_drift_frames(7, frames, spacing_m);
    // A tag every 4 m along the drift, 0.4 m to the side: each frame sees one or two.
    let tags: Vec<PaintedTag> = (0..15)
        .map(|i| PaintedTag {
            id: (i * 7 % 587) as u32,
            world_from_tag: Pose2::new(3.0 + i as f64 * 4.0, 0.6, i as f64 * 0.7),
            size_m: 0.25,
        })
        .collect();
    let (_, tagged) =
        timtam_core::simulate::render_drift_frames_with_tags(7, frames, spacing_m, tags);
    let whole = DetectorSettings::for_camera(&camera, (0.25, 0.25));
    let quick = DetectorSettings {
        enclosing_only: true,
        ..whole
    };
    for (what, images, settings) in [
        ("no tag in view, whole search", &plain, whole),
        ("no tag in view, first pass", &plain, quick),
        ("tags in view, whole search", &tagged, whole),
        ("tags in view, first pass", &tagged, quick),
    ] {
        let start = Instant::now();
        let found: usize = images
            .iter()
            .map(|im| detect(im, &camera, &settings).len())
            .sum();
        let serial_s = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let again: usize = images
            .par_iter()
            .map(|im| detect(im, &camera, &settings).len())
            .sum();
        let parallel_s = start.elapsed().as_secs_f64();
        println!(
            "frames with {what}: {:.2} ms a frame on one thread, {:.2} ms on {} cores ({:.0} frames/s); {found} tags found ({again} in parallel)",
            1e3 * serial_s / images.len() as f64,
            1e3 * parallel_s / images.len() as f64,
            rayon::current_num_threads(),
            images.len() as f64 / parallel_s
        );
    }
    Ok(())
}

/// `timtam bench register`: each rendered frame registered to its next two, on one
/// thread and on all cores, with the error against the poses they were rendered at.
pub fn register(
    frames: usize,
    spacing_m: f64,
    params: timtam_core::params::Params,
    lens: timtam_core::simulate::SimLens,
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
    let start = Instant::now();
    let maps: Vec<FrameMap> = (0..frames).map(prepare).collect();
    let prepare_s = start.elapsed().as_secs_f64();
    let serial: Vec<Option<(f64, bool)>> = pairs.iter().map(|p| one(&maps, p)).collect();
    let serial_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let maps: Vec<FrameMap> = (0..frames).into_par_iter().map(prepare).collect();
    let parallel: Vec<Option<(f64, bool)>> = pairs.par_iter().map(|p| one(&maps, p)).collect();
    let parallel_s = start.elapsed().as_secs_f64();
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

/// `timtam bench stages`: per-stage cost of the build on one thread (best of five
/// passes), for finding where the time goes.
pub fn stages(frames: usize) -> Result<()> {
    use timtam_core::mosaic::{LevelMosaic, TileStore};
    use timtam_core::preprocess::{
        NormaliseScratch, PreparedFrame, ProjectionTable, patch_normalise_into, warp_into,
    };
    let (camera, images) = timtam_core::simulate::render_drift_frames(7, 8, 0.5);
    let params = MosaicParams::default();
    let table = ProjectionTable::new(&camera, params.resolution_m * 4.0);
    let (mut value, mut valid, mut out) = (Vec::new(), Vec::new(), Vec::new());
    let mut scratch = NormaliseScratch::default();
    let mut level = LevelMosaic::new(
        None,
        params.resolution_m,
        params.tau,
        TileStore::in_memory(params.tile_px, usize::MAX),
    );
    let (mut best_warp, mut best_norm, mut best_add) = (f64::MAX, f64::MAX, f64::MAX);
    let mut pixels = 0u64;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    pool.install(|| -> Result<()> {
        for pass in 0..5 {
            let (mut warp, mut norm, mut add) = (0.0, 0.0, 0.0);
            pixels = 0;
            for i in 0..frames {
                let pose = Pose2::new(
                    pass as f64 * 400.0 + i as f64 * 0.5,
                    0.0,
                    0.01 * (i % 7) as f64,
                );
                let t = Instant::now();
                let rect = warp_into(
                    &images[i % images.len()],
                    &table,
                    &pose,
                    params.resolution_m,
                    &mut value,
                    &mut valid,
                );
                warp += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let (w, h) = (rect.width as usize, rect.height as usize);
                patch_normalise_into(
                    &value,
                    &valid,
                    w,
                    h,
                    params.l_patch as usize,
                    params.gamma_r as f32,
                    &mut scratch,
                    &mut out,
                );
                norm += t.elapsed().as_secs_f64();
                pixels += (w * h) as u64;
                let frame = PreparedFrame {
                    rect,
                    value: std::mem::take(&mut out),
                    valid: std::mem::take(&mut valid),
                };
                let t = Instant::now();
                level.add_frame(&frame).context("adding a frame")?;
                add += t.elapsed().as_secs_f64();
                out = frame.value;
                valid = frame.valid;
            }
            best_warp = best_warp.min(warp);
            best_norm = best_norm.min(norm);
            best_add = best_add.min(add);
        }
        Ok(())
    })?;
    let px = pixels as f64 / frames as f64;
    let row = |name: &str, t: f64| {
        println!(
            "{name:>10}: {:6.3} ms/frame {:5.2} ns/px",
            t / frames as f64 * 1e3,
            t / pixels as f64 * 1e9
        )
    };
    println!("{frames} frames of {px:.0} mosaic pixels, one thread, best of 5");
    row("warp", best_warp);
    row("normalise", best_norm);
    row("accord", best_add);
    row("total", best_warp + best_norm + best_add);
    Ok(())
}

/// `timtam bench refine`: per-query refinement time on one thread for a
/// `query_width_m` × `query_height_m` footprint, over growing search windows.
pub fn refine(survey_path: &std::path::Path, width_m: f64, height_m: f64) -> Result<()> {
    use timtam_core::refine::SearchOptions;
    let (survey, params, map) = refine_setup(survey_path, width_m, height_m)?;
    let queries: Vec<_> = survey
        .usable_frames(timtam_core::Role::Query)
        .filter_map(|(_, f)| Some((f, f.coarse?, f.gt?)))
        .collect();
    let images: Vec<_> = queries
        .iter()
        .map(|(f, _, _)| timtam_core::imageio::load_gray(&survey.image_path(f)))
        .collect::<std::result::Result<_, _>>()
        .map_err(anyhow::Error::msg)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    println!(
        "{} queries, footprint {:.0}x{:.0} px at {} m/px, {} headings, one thread",
        queries.len(),
        width_m / params.mosaic.resolution_m,
        height_m / params.mosaic.resolution_m,
        params.mosaic.resolution_m,
        2 * (params.refine.rot_rad / params.refine.rot_step_rad + 1e-9).floor() as usize + 1
    );
    println!(
        "{:>34} {:>10} {:>9} {:>9} {:>11} {:>8}",
        "window, confidence", "median_ms", "mean_ms", "p95_ms", "within_5cm", "applied"
    );
    let sigma = timtam_core::survey::CoarseSigma {
        axial_m: 0.5,
        traverse_m: 0.2,
        theta_rad: 3f64.to_radians(),
    };
    let mut runs: Vec<(String, timtam_core::params::RefineParams)> = Vec::new();
    for (axial, traverse) in [(0.5, 0.25), (1.0, 0.5), (2.0, 1.0)] {
        let mut p = params.refine.clone();
        p.axial_m = axial;
        p.traverse_m = traverse;
        runs.push((format!("±{axial} x ±{traverse} m, ratio"), p));
    }
    for kind in timtam_core::params::ConfidenceKind::ALL {
        let mut p = timtam_core::refine::sigma_window(&params.refine, &sigma);
        p.confidence = kind;
        if kind == timtam_core::params::ConfidenceKind::Calibrated {
            p.threshold = 0.9;
        }
        runs.push((
            format!(
                "3 sigma (±{:.1} x ±{:.1} m x ±{:.0}°), {}",
                p.axial_m,
                p.traverse_m,
                p.rot_rad.to_degrees(),
                kind.name()
            ),
            p,
        ));
    }
    for (label, p) in &runs {
        let mut times = Vec::new();
        let (mut good, mut applied) = (0, 0);
        pool.install(|| {
            for ((f, coarse, gt), image) in queries.iter().zip(&images) {
                let Some(level) = map.level(&f.level) else {
                    continue;
                };
                let start = Instant::now();
                let r = timtam_core::refine::refine(
                    level,
                    map.resolution_m,
                    image,
                    survey.camera(f),
                    *coarse,
                    p,
                    &params.mosaic,
                    SearchOptions::default(),
                );
                times.push(start.elapsed().as_secs_f64() * 1e3);
                good += (r.refined.distance(gt) < 0.05) as usize;
                applied += r.applied as usize;
            }
        });
        let Some(t) = timtam_core::evaluate::Stats::of(&times) else {
            continue;
        };
        println!(
            "{label:>34} {:>10.1} {:>9.1} {:>9.1} {:>11} {:>8}",
            t.median, t.mean, t.p95, good, applied
        );
    }
    Ok(())
}

/// `timtam bench refine --exhaustive-check`: the fast search against the exhaustive one
/// on every query: how often they agree within one pixel and one heading step.
pub fn refine_agreement(survey_path: &std::path::Path, width_m: f64, height_m: f64) -> Result<()> {
    use rayon::prelude::*;
    use timtam_core::refine::SearchOptions;
    let (survey, params, map) = refine_setup(survey_path, width_m, height_m)?;
    let queries: Vec<_> = survey
        .usable_frames(timtam_core::Role::Query)
        .filter_map(|(_, f)| Some((f, f.coarse?)))
        .collect();
    let r = params.mosaic.resolution_m;
    let rows: Vec<(String, bool, f64, f64, String)> = queries
        .par_iter()
        .filter_map(|(f, coarse)| {
            let level = map.level(&f.level)?;
            let image = timtam_core::imageio::load_gray(&survey.image_path(f)).ok()?;
            let camera = survey.camera(f);
            let t = Instant::now();
            let fast = timtam_core::refine::refine(
                level,
                r,
                &image,
                camera,
                *coarse,
                &params.refine,
                &params.mosaic,
                SearchOptions::default(),
            );
            let fast_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let full = timtam_core::refine::refine(
                level,
                r,
                &image,
                camera,
                *coarse,
                &params.refine,
                &params.mosaic,
                SearchOptions {
                    exhaustive: true,
                    ..SearchOptions::default()
                },
            );
            let full_ms = t.elapsed().as_secs_f64() * 1e3;
            let same = fast.refined.distance(&full.refined) <= 1.5 * r
                && timtam_core::geometry::angle_diff(fast.refined.theta, full.refined.theta).abs()
                    <= 1.5 * params.refine.rot_step_rad;
            let detail = format!(
                "fast ({:.3}, {:.3}, {:.2}°) score {:.3} confidence {:.3}; exhaustive ({:.3}, {:.3}, {:.2}°) score {:.3}",
                fast.refined.x,
                fast.refined.y,
                fast.refined.theta.to_degrees(),
                fast.score,
                fast.confidence,
                full.refined.x,
                full.refined.y,
                full.refined.theta.to_degrees(),
                full.score
            );
            Some((f.frame_id.clone(), same, fast_ms, full_ms, detail))
        })
        .collect();
    let agree = rows.iter().filter(|r| r.1).count();
    for (id, _, fast, full, detail) in rows.iter().filter(|r| !r.1) {
        println!(
            "  {id}: fast and exhaustive differ (fast {fast:.0} ms, exhaustive {full:.0} ms): {detail}"
        );
    }
    let median = |k: fn(&(String, bool, f64, f64, String)) -> f64, digits: usize| {
        let values: Vec<f64> = rows.iter().map(k).collect();
        timtam_core::evaluate::or_none_text(timtam_core::evaluate::Stats::of(&values), |s| {
            format!("{:.digits$} ms", s.median)
        })
    };
    println!(
        "{agree}/{} queries agree ({}) within one pixel and one heading step; median {} fast, {} exhaustive",
        rows.len(),
        timtam_core::evaluate::or_none_text(
            timtam_core::evaluate::fraction(agree, rows.len()),
            |f| format!("{:.1}%", 100.0 * f)
        ),
        median(|r| r.2, 1),
        median(|r| r.3, 0),
    );
    Ok(())
}

/// The survey, parameters (with the matched footprint) and built map the refinement
/// benchmarks run on.
fn refine_setup(
    survey_path: &std::path::Path,
    width_m: f64,
    height_m: f64,
) -> Result<(
    timtam_core::Survey,
    timtam_core::params::Params,
    timtam_core::refine::RefineMap,
)> {
    let survey = timtam_core::Survey::load(survey_path)
        .with_context(|| format!("loading {}", survey_path.display()))?;
    let mut params = timtam_core::params::Params::default();
    params.refine.query_width_m = width_m;
    params.refine.query_height_m = height_m;
    let (mut built, _) = timtam_core::pipeline::build_in_memory(
        &survey,
        &params,
        &mut |_| {},
        &AtomicBool::new(false),
    )?;
    let map = timtam_core::refine::RefineMap::from_built(&mut built, params.mosaic.resolution_m)?;
    Ok((survey, params, map))
}

/// The studio's per-frame cost on a long map, without a GPU: the UI pass, texture
/// creation and tessellation (what the UI thread does each frame), with the whole map
/// in view and zoomed in, and while panning.
pub fn studio(length_m: f64, frames: usize) -> Result<()> {
    use crate::studio::Studio;
    let dir = std::env::temp_dir().join(format!("timtam-bench-studio-{length_m:.0}m"));
    if !dir.join("survey.json").exists() {
        eprintln!(
            "simulating a {length_m} m mine into {} (once)",
            dir.display()
        );
        let config = timtam_core::simulate::SimConfig {
            length_m,
            image_format: timtam_core::simulate::ImageFormat::Jpeg,
            ..Default::default()
        };
        timtam_core::simulate::simulate(&config, &dir)
            .with_context(|| format!("simulating into {}", dir.display()))?;
    }
    let mut studio = Studio::new(None);
    studio.open(&dir);
    let ctx = egui::Context::default();
    let size = egui::vec2(1400.0, 860.0);
    let input = |events: Vec<egui::Event>| egui::RawInput {
        screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, size)),
        events,
        ..Default::default()
    };
    let start = Instant::now();
    while studio.map.levels.is_empty() || studio.jobs.any_running() {
        let mut out = ctx.run_ui(input(vec![]), |ui| studio.ui(ui));
        // No GPU here: the texture uploads are made, then dropped.
        out.textures_delta.clear();
        let _ = ctx.tessellate(out.shapes, out.pixels_per_point);
        std::thread::sleep(std::time::Duration::from_millis(20));
        anyhow::ensure!(start.elapsed().as_secs() < 600, "the build did not finish");
    }
    let tiles: usize = studio.map.levels.iter().map(|l| l.tiles.len()).sum();
    eprintln!(
        "{} reference frames, {tiles} tiles, built in the studio in {:.1} s",
        studio.map.frames_done,
        start.elapsed().as_secs_f64()
    );
    // Each measured frame: `before` changes the view, then one full UI pass and its
    // tessellation. The first frame of a view includes making its textures.
    let measure = |label: &str, studio: &mut Studio, before: &dyn Fn(&mut Studio, usize)| {
        let mut times = Vec::new();
        for k in 0..frames.max(2) {
            before(studio, k);
            let t = Instant::now();
            let mut out = ctx.run_ui(
                input(vec![egui::Event::PointerMoved(egui::pos2(500.0, 430.0))]),
                |ui| studio.ui(ui),
            );
            out.textures_delta.clear();
            std::hint::black_box(ctx.tessellate(out.shapes, out.pixels_per_point));
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let Some(s) = timtam_core::evaluate::Stats::of(&times[1..]) else {
            return;
        };
        println!(
            "{label:<40} first frame {:7.1} ms, then median {:5.2} ms, p95 {:5.2} ms, max {:5.2} ms",
            times[0],
            s.median,
            s.p95,
            times[1..].iter().copied().fold(0.0, f64::max)
        );
    };
    studio.fit_pending = true;
    measure("whole map in view (fit)", &mut studio, &|_, _| {});
    measure("zoomed in, 1 cm a point", &mut studio, &|s, k| {
        if k == 0 {
            s.view.metres_per_point = 0.01;
        }
    });
    measure(
        "panning 0.5 m a frame at 1 cm a point",
        &mut studio,
        &|s, _| {
            s.view.centre_in_world[0] += 0.5;
        },
    );
    measure(
        "panning 10 m a frame at 10 cm a point",
        &mut studio,
        &|s, k| {
            if k == 0 {
                s.view.metres_per_point = 0.1;
            }
            s.view.centre_in_world[0] += 10.0;
        },
    );
    Ok(())
}

/// `timtam bench edit`: in the studio (headless, no GPU, as `bench studio`), the time
/// from an anchor moved by 2 mm to the re-solved map on the canvas (the build job done),
/// `moves` times after the first build; the first look's time beside it.
pub fn edit(survey: &std::path::Path, moves: usize) -> Result<()> {
    use crate::studio::Studio;
    use crate::studio::project::EditKind;
    let mut studio = Studio::new(None);
    studio.open(survey);
    let ctx = egui::Context::default();
    let input = egui::RawInput {
        screen_rect: Some(egui::Rect::from_min_size(
            egui::Pos2::ZERO,
            egui::vec2(1400.0, 860.0),
        )),
        ..Default::default()
    };
    let frame = |studio: &mut Studio| {
        let mut out = ctx.run_ui(input.clone(), |ui| studio.ui(ui));
        out.textures_delta.clear();
        let _ = ctx.tessellate(out.shapes, out.pixels_per_point);
    };
    let start = Instant::now();
    let mut first_look = None;
    while studio.map.levels.is_empty() || studio.jobs.any_running() {
        frame(&mut studio);
        if first_look.is_none() && !studio.map.levels.is_empty() {
            first_look = Some(start.elapsed().as_secs_f64());
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
        anyhow::ensure!(start.elapsed().as_secs() < 600, "the build did not finish");
    }
    let built = start.elapsed().as_secs_f64();
    anyhow::ensure!(
        !studio.project.editable.anchors.is_empty(),
        "{} has no anchor to move",
        survey.display()
    );
    let mut times = Vec::new();
    for k in 0..moves.max(1) {
        let t = Instant::now();
        studio.edit(EditKind::Anchors, "Move anchor", |e| {
            e.anchors[0].pose.x += if k % 2 == 0 { 0.002 } else { -0.002 };
        });
        while studio.jobs.any_running() {
            frame(&mut studio);
            std::thread::sleep(std::time::Duration::from_millis(2));
            anyhow::ensure!(t.elapsed().as_secs() < 600, "the rebuild did not finish");
        }
        frame(&mut studio);
        times.push(t.elapsed().as_secs_f64());
    }
    let Some(s) = timtam_core::evaluate::Stats::of(&times) else {
        anyhow::bail!("nothing was timed");
    };
    println!(
        "{}: first look {:.2} s, registered map {built:.2} s after opening; an anchor moved by 2 mm: the re-solved map in {:.3} s median, {:.3} s max over {} moves",
        survey.display(),
        first_look.unwrap_or(built),
        s.median,
        times.iter().copied().fold(0.0, f64::max),
        times.len()
    );
    Ok(())
}
