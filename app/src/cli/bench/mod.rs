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

mod refine;
mod register;
mod studio;

pub use refine::{refine, refine_agreement};
pub use register::register;
use register::register_sequence;
pub use studio::{edit, studio};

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
