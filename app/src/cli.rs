//! Argument parsing and the subcommands.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use timtam_core::Survey;
use timtam_core::params::Params;
use timtam_core::pipeline;
use timtam_core::simulate::{self, ImageFormat, SimConfig, SimLens};

#[derive(Parser)]
#[command(
    name = "timtam",
    version,
    about = "Ceiling-mosaic maps of mine tunnels and single-camera localisation against them",
    long_about = "Ceiling-mosaic maps of mine tunnels and single-camera localisation against them.\n\nWith no subcommand, opens the desktop studio on the bundled sample survey."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Clone, Copy, ValueEnum)]
enum LensArg {
    Pinhole,
    Fisheye,
}

#[derive(Clone, Copy, ValueEnum)]
enum FormatArg {
    Png,
    Jpeg,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum CoarseMode {
    /// The survey's coarse columns; simulated from ground truth where absent.
    Survey,
    /// Wi-Fi localisation on the pose graph, aligned with the query run's odometry.
    Wifi,
}

/// Where the queries' coarse poses come from, and how missing ones are simulated.
#[derive(clap::Args, Clone, Copy)]
struct CoarseArgs {
    /// The coarse stage.
    #[arg(long = "coarse", value_enum, default_value = "survey")]
    mode: CoarseMode,
    /// Axial sigma, metres.
    #[arg(long = "coarse-axial-m", default_value_t = 0.5)]
    coarse_axial_m: f64,
    /// Traverse sigma, metres.
    #[arg(long = "coarse-traverse-m", default_value_t = 0.2)]
    coarse_traverse_m: f64,
    /// Heading sigma, degrees.
    #[arg(long = "coarse-heading-deg", default_value_t = 3.0)]
    coarse_heading_deg: f64,
    /// Seed of the simulated coarse estimates.
    #[arg(long = "coarse-seed", default_value_t = 1)]
    coarse_seed: u64,
}

impl CoarseMode {
    fn name(&self) -> &'static str {
        match self {
            CoarseMode::Survey => "survey",
            CoarseMode::Wifi => "wifi",
        }
    }
}

impl CoarseArgs {
    fn noise(&self) -> timtam_core::evaluate::CoarseNoise {
        timtam_core::evaluate::CoarseNoise {
            axial_m: self.coarse_axial_m,
            traverse_m: self.coarse_traverse_m,
            heading_rad: self.coarse_heading_deg.to_radians(),
            seed: self.coarse_seed,
        }
    }
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Mosaic build throughput on 640x480 frames rendered in memory, 1 cm/px.
    Build {
        /// Tunnel lengths to build, metres (comma-separated): shows how time grows.
        #[arg(long = "length-m", value_delimiter = ',', default_values_t = vec![125.0, 250.0, 500.0, 1000.0])]
        lengths_m: Vec<f64>,
        /// Distance between frames.
        #[arg(long = "spacing-m", default_value_t = 0.5)]
        spacing_m: f64,
        /// Tiles kept in memory before spilling to disk (default: the parameter default).
        #[arg(long = "max-resident-tiles")]
        max_resident_tiles: Option<usize>,
        /// One thread only.
        #[arg(long)]
        serial: bool,
        /// How many distinct frames to render for the benchmark.
        #[arg(long = "distinct-frames", default_value_t = 48)]
        distinct_frames: usize,
        /// Also write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Per-stage cost of the mosaic build on one thread (warp, normalise, accord).
    Stages {
        #[arg(long, default_value_t = 200)]
        frames: usize,
    },
    /// Per-query refinement time over growing search windows (one thread).
    Refine {
        /// The survey to build and refine (default: the bundled sample).
        #[arg(long, default_value = "assets/sample-survey")]
        survey: PathBuf,
        /// Matched footprint along the camera's forward axis, metres.
        #[arg(long = "width-m", default_value_t = 2.0)]
        width_m: f64,
        /// Matched footprint across, metres.
        #[arg(long = "height-m", default_value_t = 1.5)]
        height_m: f64,
        /// Compare the fast search with the exhaustive one on every query instead.
        #[arg(long = "exhaustive-check")]
        exhaustive_check: bool,
    },
    /// The studio's UI-thread cost per frame on a long simulated map (no GPU).
    Studio {
        #[arg(long = "length-m", default_value_t = 1000.0)]
        length_m: f64,
        #[arg(long, default_value_t = 60)]
        frames: usize,
    },
    /// The anchor adjustment (reference poses) on a long drifting odometry chain.
    Poses {
        #[arg(long, default_value_t = 5000)]
        frames: usize,
        /// An anchor every this many frames (and one on the last).
        #[arg(long = "anchor-every", default_value_t = 250)]
        anchor_every: usize,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Open the desktop studio on a survey folder or project file (default: the sample).
    Studio { path: Option<PathBuf> },
    /// Benchmarks (throughput, memory).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Refine every query frame's coarse pose against a built map.
    Refine {
        map: PathBuf,
        survey: PathBuf,
        /// Where to write the results (JSON).
        #[arg(long)]
        json: PathBuf,
        /// Refinement parameters (the mosaic parameters are always the map's).
        #[arg(long)]
        params: Option<PathBuf>,
        #[command(flatten)]
        coarse: CoarseArgs,
    },
    /// Build the map, refine every query and evaluate against ground truth.
    Eval {
        survey: PathBuf,
        /// Where to write the evaluation (JSON).
        #[arg(long)]
        json: PathBuf,
        #[arg(long)]
        params: Option<PathBuf>,
        #[command(flatten)]
        coarse: CoarseArgs,
    },
    /// Wi-Fi coarse localisation: every scan's likelihood over the pose-graph nodes.
    Rssi {
        survey: PathBuf,
        /// Where to write the likelihoods (JSON).
        #[arg(long)]
        json: PathBuf,
        /// A PARAMS.json (its `wifi` section is the path-loss model).
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Fit the path-loss model (global and per AP) to scans with known positions.
    RssiFit {
        survey: PathBuf,
        /// Write a PARAMS.json holding the fitted model (other sections from --params).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write the whole fit report (JSON).
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Write a Rerun recording: mosaic layers, trajectories, pose graph with RSSI
    /// likelihoods, access points and every query's refinement.
    ExportRrd {
        survey: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        params: Option<PathBuf>,
        #[command(flatten)]
        coarse: CoarseArgs,
    },
    /// Write anchors, pose-graph nodes and edges, access points (and, with --results,
    /// refinement results) as GeoJSON in the survey's local metric frame.
    ExportGeojson {
        survey: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// A `timtam refine` or `timtam eval` JSON whose results to include.
        #[arg(long)]
        results: Option<PathBuf>,
    },
    /// Write the anchored reference trajectory and the pose graph as g2o
    /// (`OUT/trajectory.g2o`, `OUT/pose_graph.g2o`).
    ExportG2o {
        survey: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Read a g2o pose graph (2-D or 3-D, e.g. a public SLAM dataset) and summarise it.
    ImportG2o {
        file: PathBuf,
        /// Also write it as timtam `nodes.csv` / `edges.csv` into this folder.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Build the ceiling mosaic of every level of a survey into a map folder.
    Build {
        survey: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// A PARAMS.json with any subset of the tunables.
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Write a simulated survey log (two-level mine, mapping and query runs, Wi-Fi).
    Simulate {
        /// Output folder (created; existing files of a survey are replaced).
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Length of the main drift; the other galleries scale with it.
        #[arg(long = "length-m", default_value_t = 60.0)]
        length_m: f64,
        /// A photograph to use as the ceiling's texture (tiled, mirrored).
        #[arg(long)]
        texture: Option<PathBuf>,
        /// Metres one texture pixel covers (default: the photo's shorter side spans 6 m).
        #[arg(long = "texture-m-per-px")]
        texture_m_per_px: Option<f64>,
        #[arg(long, value_enum, default_value = "pinhole")]
        lens: LensArg,
        /// Number of upward cameras: 1 (middle) or 3 (left, middle, right).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=3))]
        cameras: u8,
        #[arg(long = "image-format", value_enum, default_value = "png")]
        image_format: FormatArg,
        /// JPEG quality, 1 to 100 (with --image-format jpeg).
        #[arg(long = "jpeg-quality", default_value_t = 90)]
        jpeg_quality: u8,
        #[arg(long = "ref-spacing-m", default_value_t = 0.5)]
        ref_spacing_m: f64,
        #[arg(long = "query-spacing-m", default_value_t = 2.0)]
        query_spacing_m: f64,
        /// Coarse-estimate noise sigmas for queries: axial metres.
        #[arg(long = "coarse-axial-m", default_value_t = 0.5)]
        coarse_axial_m: f64,
        /// Coarse-estimate noise: traverse metres.
        #[arg(long = "coarse-traverse-m", default_value_t = 0.2)]
        coarse_traverse_m: f64,
        /// Coarse-estimate noise: heading degrees.
        #[arg(long = "coarse-heading-deg", default_value_t = 3.0)]
        coarse_heading_deg: f64,
    },
}

pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => crate::studio::run(default_survey()),
        Some(Command::Studio { path }) => crate::studio::run(path.unwrap_or_else(default_survey)),
        Some(Command::Bench(BenchCommand::Build {
            lengths_m,
            spacing_m,
            max_resident_tiles,
            serial,
            distinct_frames,
            json,
        })) => crate::bench::build(&crate::bench::BuildBench {
            lengths_m,
            spacing_m,
            max_resident_tiles,
            serial,
            distinct_frames,
            json,
        }),
        Some(Command::Bench(BenchCommand::Refine {
            survey,
            width_m,
            height_m,
            exhaustive_check,
        })) => {
            if exhaustive_check {
                crate::bench::refine_agreement(&survey, width_m, height_m)
            } else {
                crate::bench::refine(&survey, width_m, height_m)
            }
        }
        Some(Command::Bench(BenchCommand::Studio { length_m, frames })) => {
            crate::bench::studio(length_m, frames)
        }
        Some(Command::Bench(BenchCommand::Stages { frames })) => {
            crate::bench::stages(frames.max(1))
        }
        Some(Command::Bench(BenchCommand::Poses {
            frames,
            anchor_every,
        })) => crate::bench::poses(frames.max(2), anchor_every),
        Some(Command::Refine {
            map,
            survey,
            json,
            params,
            coarse,
        }) => refine(&map, &survey, &json, params.as_deref(), &coarse),
        Some(Command::Eval {
            survey,
            json,
            params,
            coarse,
        }) => eval(&survey, &json, params.as_deref(), &coarse),
        Some(Command::Build {
            survey,
            out,
            params,
        }) => build(&survey, &out, params.as_deref()),
        Some(Command::Rssi {
            survey,
            json,
            params,
        }) => rssi(&survey, &json, params.as_deref()),
        Some(Command::ExportRrd {
            survey,
            out,
            params,
            coarse,
        }) => crate::export::rrd(&survey, &out, params.as_deref(), &coarse.noise()),
        Some(Command::ExportGeojson {
            survey,
            out,
            results,
        }) => crate::export::geojson(&survey, &out, results.as_deref()),
        Some(Command::ExportG2o { survey, out }) => crate::export::g2o(&survey, &out),
        Some(Command::ImportG2o { file, out }) => crate::export::import_g2o(&file, out.as_deref()),
        Some(Command::RssiFit {
            survey,
            out,
            json,
            params,
        }) => rssi_fit(&survey, out.as_deref(), json.as_deref(), params.as_deref()),
        Some(Command::Simulate {
            out,
            seed,
            length_m,
            texture,
            texture_m_per_px,
            lens,
            cameras,
            image_format,
            jpeg_quality,
            ref_spacing_m,
            query_spacing_m,
            coarse_axial_m,
            coarse_traverse_m,
            coarse_heading_deg,
        }) => {
            let config = SimConfig {
                seed,
                length_m,
                reference_spacing_m: ref_spacing_m,
                query_spacing_m,
                coarse_sigma: [
                    coarse_axial_m,
                    coarse_traverse_m,
                    coarse_heading_deg.to_radians(),
                ],
                lens: match lens {
                    LensArg::Pinhole => SimLens::Pinhole,
                    LensArg::Fisheye => SimLens::Fisheye,
                },
                cameras: cameras as usize,
                image_format: match image_format {
                    FormatArg::Png => ImageFormat::Png,
                    FormatArg::Jpeg => ImageFormat::Jpeg,
                },
                jpeg_quality,
                render_images: true,
                texture,
                texture_metres_per_pixel: texture_m_per_px,
            };
            let bar = progress_bar("rendering frames");
            let data = simulate::simulate_with_progress(&config, &out, &|done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .with_context(|| format!("simulating into {}", out.display()))?;
            bar.finish_and_clear();
            let refs = data
                .frames
                .iter()
                .filter(|f| f.role == timtam_core::Role::Reference)
                .count();
            eprintln!(
                "wrote {}: {} reference and {} query frames, {} anchors, {} access points, {} scans",
                out.display(),
                refs,
                data.frames.len() - refs,
                data.all_anchors().len(),
                data.access_points.len(),
                data.scans.len()
            );
            Ok(())
        }
    }
}

/// The bundled sample survey: beside the executable's workspace when run from a
/// checkout, else `assets/sample-survey` under the current folder.
fn default_survey() -> PathBuf {
    let built_in = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey");
    if built_in.join("survey.json").exists() {
        built_in
    } else {
        PathBuf::from("assets/sample-survey")
    }
}

/// A progress bar on stderr when it is a terminal; hidden otherwise.
pub(crate) fn progress_bar(message: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    if std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
    } else {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_message(message);
    bar
}

pub(crate) fn load_params(path: Option<&std::path::Path>) -> Result<Params> {
    match path {
        Some(p) => Ok(Params::load(p)?),
        None => Ok(Params::default()),
    }
}

pub(crate) fn load_survey(path: &std::path::Path) -> Result<Survey> {
    let survey =
        Survey::load(path).with_context(|| format!("loading survey {}", path.display()))?;
    for w in &survey.warnings {
        eprintln!("warning: {w}");
    }
    Ok(survey)
}

fn build(
    survey_path: &std::path::Path,
    out: &std::path::Path,
    params: Option<&std::path::Path>,
) -> Result<()> {
    let params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("building mosaic");
    let cancel = AtomicBool::new(false);
    let report = pipeline::build_map(
        &survey,
        &params,
        out,
        &mut |p| {
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
        &cancel,
    )
    .with_context(|| format!("building {}", out.display()))?;
    bar.finish_and_clear();
    for s in &report.skipped {
        eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
    }
    let m = &report.manifest;
    for level in &m.levels {
        eprintln!(
            "level {}: {} frames, {}x{} px at {} m/px",
            level.level.as_deref().unwrap_or("(single)"),
            level.frames,
            level.width,
            level.height,
            level.resolution_m
        );
    }
    eprintln!(
        "wrote {}/map.json: {} frames used, {} skipped, {:.2} s",
        out.display(),
        m.frames_used,
        m.frames_skipped.len(),
        report.build_s
    );
    Ok(())
}

pub(crate) fn write_json(path: &std::path::Path, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value)? + "\n";
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        timtam_core::io::create_dir_all(parent)?;
    }
    // The error names the file already.
    timtam_core::io::write_atomic(path, text.as_bytes())?;
    Ok(())
}

fn refine_all(
    survey: &Survey,
    map: &timtam_core::refine::RefineMap,
    params: &Params,
    coarse: &CoarseArgs,
) -> Result<RefineOutcome> {
    let noise = coarse.noise();
    let wifi = match coarse.mode {
        CoarseMode::Survey => None,
        CoarseMode::Wifi => Some(wifi_coarse(survey, params)?),
    };
    let source = match &wifi {
        None => pipeline::CoarseSource::Survey(&noise),
        Some(w) => pipeline::CoarseSource::Wifi(w),
    };
    let bar = progress_bar("refining queries");
    let cancel = AtomicBool::new(false);
    let out = pipeline::refine_queries(
        survey,
        map,
        params,
        &source,
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
        &cancel,
    )?;
    bar.finish_and_clear();
    for s in &out.1 {
        eprintln!("skipped frame {}: {}", s.frame_id, s.reason);
    }
    Ok(RefineOutcome {
        results: out.0,
        skipped: out.1,
        wifi,
    })
}

struct RefineOutcome {
    results: Vec<pipeline::QueryResult>,
    skipped: Vec<timtam_core::survey::SkippedFrame>,
    /// The Wi-Fi coarse poses, in `--coarse wifi` mode.
    wifi: Option<WifiCoarsePoses>,
}

/// The two-stage figures: how many usable queries got a Wi-Fi coarse pose and how many
/// ended within the success radius of the truth.
fn two_stage_summary(
    survey: &Survey,
    wifi: &WifiCoarsePoses,
    results: &[pipeline::QueryResult],
) -> serde_json::Value {
    let usable: Vec<&timtam_core::Frame> = survey
        .usable_frames(timtam_core::Role::Query)
        .map(|(_, f)| f)
        .collect();
    let with_gt = usable.iter().filter(|f| f.gt.is_some()).count();
    let available = usable
        .iter()
        .filter(|f| matches!(wifi.get(&f.frame_id), Some(Ok(_))))
        .count();
    let err = |p: [f64; 3], g: [f64; 3]| (p[0] - g[0]).hypot(p[1] - g[1]);
    let succeeded = results
        .iter()
        .filter(|r| {
            r.gt.is_some_and(|g| err(r.final_pose, g) < timtam_core::evaluate::SUCCESS_M)
        })
        .count();
    let frac = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    let coarse: Vec<f64> = results
        .iter()
        .filter_map(|r| Some(err(r.coarse, r.gt?)))
        .collect();
    let c = timtam_core::evaluate::Stats::of(&coarse);
    serde_json::json!({
        "queries": usable.len(),
        "wifi_available": available,
        "availability": frac(available, usable.len()),
        "succeeded": succeeded,
        "success_rate": frac(succeeded, with_gt),
        "success_m": timtam_core::evaluate::SUCCESS_M,
        "wifi_coarse_error_m": {"mean": c.mean, "median": c.median, "p95": c.p95},
    })
}

type WifiCoarsePoses = std::collections::HashMap<
    String,
    std::result::Result<timtam_core::wifi::WifiCoarse, timtam_core::wifi::WifiCoarseMiss>,
>;

fn wifi_coarse(survey: &Survey, params: &Params) -> Result<WifiCoarsePoses> {
    let graph = survey
        .graph
        .as_ref()
        .ok_or(timtam_core::wifi::WifiError::NoGraph)
        .with_context(|| format!("Wi-Fi coarse poses for {}", survey.root.display()))?;
    let scene = timtam_core::wifi::WifiScene::new(
        graph,
        &survey.access_points,
        &survey.galleries,
        &params.wifi,
    );
    for w in scene.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(timtam_core::wifi::query_coarse_poses(
        survey,
        &scene,
        &timtam_core::wifi::WifiCoarseOptions::default(),
    ))
}

fn rssi(
    survey_path: &std::path::Path,
    json: &std::path::Path,
    params: Option<&std::path::Path>,
) -> Result<()> {
    let params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let report = timtam_core::wifi::localise_survey(&survey, &params.wifi)
        .with_context(|| format!("localising the scans of {}", survey_path.display()))?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let graph = survey
        .graph
        .as_ref()
        .ok_or(timtam_core::wifi::WifiError::NoGraph)?;
    let mut doc = timtam_core::wifi::report_json(&report, graph, &params.wifi);
    if let Some(obj) = doc.as_object_mut() {
        obj.insert("survey".into(), survey_path.display().to_string().into());
    }
    write_json(json, &doc)?;
    let s = &report.summary;
    eprintln!(
        "wrote {}: {} scans, availability {:.1}% ({} available), top-1 {:.1}%, top-3 {:.1}%, median error {}, {} readings of {} unknown BSSIDs",
        json.display(),
        s.scans,
        100.0 * s.availability,
        s.available,
        100.0 * s.top1,
        100.0 * s.top3,
        s.median_error_m
            .map(|e| format!("{e:.2} m"))
            .unwrap_or_else(|| "n/a".into()),
        s.unknown_readings,
        s.unknown_bssids.len()
    );
    Ok(())
}

fn rssi_fit(
    survey_path: &std::path::Path,
    out: Option<&std::path::Path>,
    json: Option<&std::path::Path>,
    params: Option<&std::path::Path>,
) -> Result<()> {
    let mut params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let fit = timtam_core::wifi::fit_path_loss(&survey.access_points, &survey.scans)
        .with_context(|| format!("fitting the path-loss model of {}", survey_path.display()))?;
    let g = &fit.global;
    println!(
        "global: rssi_d0_dbm {:.2}  eta {:.3}  sigma_db {:.2}  ({} readings from {} positioned scans; {} unknown-AP readings left out)",
        g.rssi_d0_dbm, g.eta, g.sigma_db, g.readings, fit.scans_used, fit.unknown_readings
    );
    println!("bssid              readings  rssi_d0_dbm    eta  sigma_db");
    for a in &fit.per_ap {
        println!(
            "{:<18} {:>8}  {:>11.2} {:>6.3} {:>9.2}{}",
            a.bssid,
            a.readings,
            a.rssi_d0_dbm,
            a.eta,
            a.sigma_db,
            if a.fitted {
                ""
            } else {
                "  (global: too few readings or distances)"
            }
        );
    }
    params.wifi = fit.to_params();
    if let Some(out) = out {
        write_json(out, &serde_json::to_value(&params)?)?;
        eprintln!("wrote {} (use it with --params)", out.display());
    }
    if let Some(json) = json {
        write_json(
            json,
            &serde_json::json!({
                "format": "timtam-rssi-fit/1",
                "survey": survey_path.display().to_string(),
                "fit": fit,
            }),
        )?;
        eprintln!("wrote {}", json.display());
    }
    Ok(())
}

fn refine(
    map_dir: &std::path::Path,
    survey_path: &std::path::Path,
    json: &std::path::Path,
    params: Option<&std::path::Path>,
    coarse: &CoarseArgs,
) -> Result<()> {
    let map = timtam_core::map::Map::load(map_dir)
        .with_context(|| format!("loading map {}", map_dir.display()))?;
    let mut params = match params {
        Some(p) => Params::load(p)?,
        None => map.manifest.params.clone(),
    };
    params.mosaic = map.manifest.params.mosaic.clone();
    let survey = load_survey(survey_path)?;
    let layers = timtam_core::refine::RefineMap::from_map(&map)?;
    let RefineOutcome {
        results,
        skipped,
        wifi,
    } = refine_all(&survey, &layers, &params, coarse)?;
    let two_stage = wifi
        .as_ref()
        .map(|w| two_stage_summary(&survey, w, &results));
    let applied = results.iter().filter(|r| r.applied).count();
    write_json(
        json,
        &serde_json::json!({
            "format": "timtam-refine/1",
            "map": map_dir.display().to_string(),
            "survey": survey_path.display().to_string(),
            "params": params,
            "coarse_mode": coarse.mode.name(),
            "two_stage": two_stage,
            "results": results,
            "skipped_frames": skipped,
        }),
    )?;
    eprintln!(
        "wrote {}: {} queries, {applied} refinements applied, {} skipped",
        json.display(),
        results.len(),
        skipped.len()
    );
    Ok(())
}

fn eval(
    survey_path: &std::path::Path,
    json: &std::path::Path,
    params: Option<&std::path::Path>,
    coarse: &CoarseArgs,
) -> Result<()> {
    let params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let bar = progress_bar("building mosaic");
    let cancel = AtomicBool::new(false);
    let start = std::time::Instant::now();
    let (mut built, _) = pipeline::build_in_memory(
        &survey,
        &params,
        &mut |p| {
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
        &cancel,
    )?;
    bar.finish_and_clear();
    let build_s = start.elapsed().as_secs_f64();
    let mut skipped = built.skipped.clone();
    let layers = timtam_core::refine::RefineMap::from_built(&mut built, params.mosaic.resolution_m)
        .context("reading the mosaic")?;
    let RefineOutcome {
        results,
        skipped: query_skipped,
        wifi,
    } = refine_all(&survey, &layers, &params, coarse)?;
    skipped.extend(query_skipped);
    let two_stage = wifi
        .as_ref()
        .map(|w| two_stage_summary(&survey, w, &results));
    let summary = pipeline::evaluate_results(&results);
    let times: Vec<f64> = results.iter().map(|r| r.time_ms).collect();
    let t = timtam_core::evaluate::Stats::of(&times);
    let mut doc = serde_json::to_value(&summary)?;
    if let Some(obj) = doc.as_object_mut() {
        obj.insert("format".into(), "timtam-eval/1".into());
        obj.insert("survey".into(), survey_path.display().to_string().into());
        obj.insert("score".into(), params.refine.score.clone().into());
        obj.insert("confidence".into(), params.refine.confidence.clone().into());
        obj.insert("build_s".into(), build_s.into());
        obj.insert(
            "refine_ms_per_query".into(),
            serde_json::json!({"mean": t.mean, "median": t.median}),
        );
        obj.insert("skipped_frames".into(), serde_json::to_value(&skipped)?);
        obj.insert("coarse_mode".into(), coarse.mode.name().into());
        if let Some(t) = &two_stage {
            obj.insert("two_stage".into(), t.clone());
        }
        obj.insert("params".into(), serde_json::to_value(&params)?);
        obj.insert("results".into(), serde_json::to_value(&results)?);
    }
    write_json(json, &doc)?;
    write_eval_plots(json, &survey, &layers, &params, &results)?;
    let s = &summary;
    eprintln!(
        "{} queries: mean error {:.3} m coarse, {:.3} m final ({:.0}% reduction), median final {:.3} m, {} applied, {} harmful, confidence AUC {}",
        s.queries,
        s.coarse_error_m.mean,
        s.final_error_m.mean,
        100.0 * s.mean_error_reduction,
        s.final_error_m.median,
        s.applied,
        s.harmful,
        s.confidence_auc
            .map(|a| format!("{a:.3}"))
            .unwrap_or_else(|| "n/a".into())
    );
    if let Some(t) = &two_stage {
        eprintln!(
            "two-stage (Wi-Fi coarse): {} of {} queries had a Wi-Fi coarse pose ({:.1}%), {} ended within {} m of the truth ({:.1}%), Wi-Fi coarse error median {:.2} m",
            t["wifi_available"],
            t["queries"],
            100.0 * t["availability"].as_f64().unwrap_or(0.0),
            t["succeeded"],
            t["success_m"],
            100.0 * t["success_rate"].as_f64().unwrap_or(0.0),
            t["wifi_coarse_error_m"]["median"]
                .as_f64()
                .unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

/// PNG plots beside the evaluation JSON: error CDFs, confidence against error, and the
/// worst cases.
fn write_eval_plots(
    json: &std::path::Path,
    survey: &Survey,
    map: &timtam_core::refine::RefineMap,
    params: &Params,
    results: &[pipeline::QueryResult],
) -> Result<()> {
    use timtam_core::plots;
    let stem = json
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "eval".into());
    let dir = json.parent().unwrap_or(std::path::Path::new("."));
    let err = |p: [f64; 3], g: [f64; 3]| (p[0] - g[0]).hypot(p[1] - g[1]);
    let with_gt: Vec<(&pipeline::QueryResult, [f64; 3])> =
        results.iter().filter_map(|r| Some((r, r.gt?))).collect();
    if with_gt.is_empty() {
        return Ok(());
    }
    let coarse: Vec<f64> = with_gt.iter().map(|(r, g)| err(r.coarse, *g)).collect();
    let final_: Vec<f64> = with_gt.iter().map(|(r, g)| err(r.final_pose, *g)).collect();
    let refined: Vec<f64> = with_gt.iter().map(|(r, g)| err(r.refined, *g)).collect();
    let title = format!(
        "POSITION ERROR, {} QUERIES ({})",
        with_gt.len(),
        params.refine.score.to_uppercase()
    );
    let cdf = dir.join(format!("{stem}_error_cdf.png"));
    plots::error_cdf(
        &cdf,
        &title,
        &[
            ("COARSE", &coarse, plots::RED),
            ("FINAL", &final_, plots::GREEN),
        ],
    )?;
    let points: Vec<(f64, f64, bool)> = with_gt
        .iter()
        .zip(&refined)
        .map(|((r, _), e)| (*e, r.confidence, r.applied))
        .collect();
    let scatter = dir.join(format!("{stem}_confidence.png"));
    plots::confidence_vs_error(
        &scatter,
        "CONFIDENCE AGAINST ERROR",
        &points,
        params.refine.threshold,
        timtam_core::evaluate::SUCCESS_M,
    )?;
    let mut order: Vec<usize> = (0..with_gt.len()).collect();
    order.sort_by(|&a, &b| refined[b].total_cmp(&refined[a]));
    let cases: Vec<plots::WorstCase> = order
        .iter()
        .take(3)
        .filter_map(|&i| pipeline::best_fit_patches(survey, map, params, with_gt[i].0))
        .collect();
    let worst = dir.join(format!("{stem}_worst.png"));
    plots::worst_cases(&worst, &cases)?;
    eprintln!(
        "plots: {}, {}, {}",
        cdf.display(),
        scatter.display(),
        worst.display()
    );
    Ok(())
}
