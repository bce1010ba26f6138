//! Argument parsing and the subcommands, one module each: [`build`], [`refine`],
//! [`eval`], [`rssi`], [`simulate`], [`export`] (exports and imports), [`bag`] (ROS 2
//! bags in), [`bench`].
//! Every subcommand is a thin shell over `timtam-core`: it parses, calls the core, and
//! prints one line of what it did (errors once, with context, from `main`).

mod bag;
mod bench;
mod build;
mod calibrate;
mod eval;
mod export;
mod info;
mod plan;
mod refine;
mod rssi;
mod simulate;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use timtam_core::Survey;
use timtam_core::params::Params;

#[derive(Parser)]
#[command(
    name = "timtam",
    version,
    about = "Ceiling-mosaic maps of mine tunnels and single-camera localisation against them",
    long_about = "Ceiling-mosaic maps of mine tunnels and single-camera localisation against them.\n\nWith no subcommand, opens the desktop studio on what was open last (the bundled sample survey the first time).",
    after_help = "A first session:\n  timtam simulate /tmp/mine          a survey log to try things on\n  timtam build /tmp/mine --out /tmp/map\n  timtam eval /tmp/mine --json /tmp/eval.json\n  timtam studio /tmp/mine            curate, anchor, refine and review\n\nEach command's --help says more."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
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
    #[arg(long = "coarse-axial-m", default_value_t = 0.5, value_parser = number_in(0.0, 100.0, "m"))]
    coarse_axial_m: f64,
    /// Traverse sigma, metres.
    #[arg(long = "coarse-traverse-m", default_value_t = 0.2, value_parser = number_in(0.0, 100.0, "m"))]
    coarse_traverse_m: f64,
    /// Heading sigma, degrees.
    #[arg(long = "coarse-heading-deg", default_value_t = 3.0, value_parser = number_in(0.0, 180.0, "°"))]
    coarse_heading_deg: f64,
    /// Seed of the simulated coarse estimates.
    #[arg(long = "coarse-seed", default_value_t = 1)]
    coarse_seed: u64,
    /// Search the fixed window (`refine.axial_m`, `traverse_m`, `rot_rad`) even where
    /// the coarse pose's sigmas are known (the survey's columns or the simulated noise).
    #[arg(long = "fixed-window")]
    fixed_window: bool,
}

impl CoarseArgs {
    fn spec(&self) -> timtam_core::report::CoarseSpec {
        timtam_core::report::CoarseSpec {
            mode: self.mode(),
            noise: self.noise(),
            window: if self.fixed_window {
                timtam_core::pipeline::WindowKind::Fixed
            } else {
                timtam_core::pipeline::WindowKind::Sigma
            },
        }
    }

    fn mode(&self) -> timtam_core::report::CoarseMode {
        match self.mode {
            CoarseMode::Survey => timtam_core::report::CoarseMode::Survey,
            CoarseMode::Wifi => timtam_core::report::CoarseMode::Wifi,
        }
    }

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
        /// Also search the frames for survey marks first, as a build with `markers.csv`
        /// does (its first pass; no tag is in view), and report the two together.
        #[arg(long)]
        markers: bool,
        /// Register each frame to its next two first, as a build with registration on
        /// does (the default parameters), and report the two together.
        #[arg(long)]
        registration: bool,
        /// Also write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Per-stage cost of the mosaic build on one thread (warp, normalise, accord).
    Stages {
        /// Frames to render and build.
        #[arg(long, default_value_t = 200)]
        frames: usize,
    },
    /// Per-query refinement time over growing search windows (one thread).
    Refine {
        /// The survey to build and refine (default: the bundled sample).
        #[arg(long)]
        survey: Option<PathBuf>,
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
        /// Length of the simulated map, metres.
        #[arg(long = "length-m", default_value_t = 1000.0)]
        length_m: f64,
        /// UI frames to time.
        #[arg(long, default_value_t = 60)]
        frames: usize,
    },
    /// In the studio (headless), the time from an anchor moved by 2 mm to the re-solved
    /// map, and the first look's time.
    Edit {
        /// The survey to open (default: the bundled sample).
        #[arg(long)]
        survey: Option<PathBuf>,
        /// How many anchor moves to time.
        #[arg(long, default_value_t = 5)]
        moves: usize,
    },
    /// The pose solve on a long drifting odometry chain, with and without registration
    /// edges (each frame to its next two).
    Poses {
        /// Frames in the chain.
        #[arg(long, default_value_t = 5000)]
        frames: usize,
        /// An anchor every this many frames (and one on the last).
        #[arg(long = "anchor-every", default_value_t = 250)]
        anchor_every: usize,
    },
    /// Import speed and peak memory on a bag (e.g. one written by
    /// `scripts/survey_to_bag.py --synthetic N`), into a scratch folder.
    Import {
        /// The bag (`.mcap`, `.db3` or a rosbag2 folder).
        bag: PathBuf,
        /// Keep a frame every this many metres of odometry travel.
        #[arg(long = "keyframe-m", default_value_t = timtam_core::bag::ImportOptions::default().keyframe_m)]
        keyframe_m: f64,
    },
    /// Registration of consecutive frames (each to its next two) on 640x480 frames
    /// rendered in memory: time per pair on one thread and on all, and the error.
    Register {
        /// Frames to render and register.
        #[arg(long, default_value_t = 40)]
        frames: usize,
        /// Distance between frames.
        #[arg(long = "spacing-m", default_value_t = 0.5)]
        spacing_m: f64,
        /// Parameters to register with (`register.affine` and `register.relief` each
        /// add an affine misfit to a pair's cost; the flat field, a survey's, is not
        /// applied here); the defaults if not given.
        #[arg(long)]
        params: Option<PathBuf>,
        /// The lens the frames are rendered through.
        #[arg(long, value_enum, default_value = "pinhole")]
        lens: simulate::LensArg,
        /// Times the registration is repeated on the rendered frames; the figures are
        /// the median round's.
        #[arg(long, default_value_t = 1)]
        rounds: usize,
    },
    /// Survey-mark detection on 640x480 frames rendered in memory, with no tag in view
    /// and with one: time per frame on one thread and on all.
    Markers {
        /// Frames to render of each kind.
        #[arg(long, default_value_t = 100)]
        frames: usize,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Write a simulated survey log (two-level mine, mapping and query runs, Wi-Fi).
    #[command(
        after_help = "Examples:\n  timtam simulate /tmp/mine --length-m 200 --slip\n  timtam simulate /tmp/marks --marker-spacing-m 5 --no-anchors --lens fisheye"
    )]
    Simulate(simulate::SimulateArgs),
    /// Turn a ROS 2 bag (MCAP, rosbag2 folder or sqlite3) into a survey log.
    #[command(
        after_help = "Examples:\n  timtam import-bag run.mcap --list\n  timtam import-bag run.mcap --out /tmp/run --ceiling-distance-m 2.5"
    )]
    ImportBag(bag::ImportBagArgs),
    /// Build the ceiling mosaic of every level of a survey, or of several runs of one
    /// mine, into a map folder.
    #[command(
        after_help = "Examples:\n  timtam build assets/sample-survey --out /tmp/map\n  timtam build day1 day2 --out /tmp/map    (day2 registered to day1's map; changes found)\n  timtam build day1 day2 --out /tmp/map --initial-pose 2:d2r00000:10.5,-0.25,0.08"
    )]
    Build {
        /// The survey folder (`survey.json`, `frames.csv`, images); several make one map
        /// of several runs, in the order given: a run without anchors or markers is
        /// registered to the map of the runs before it, extends it, and replaces it
        /// where the ceiling changed.
        #[arg(required = true, num_args = 1..)]
        surveys: Vec<PathBuf>,
        /// Where one frame of a run was (`RUN:FRAME:X,Y,THETA`, RUN counting from 1):
        /// the start for registering a run whose frames have no coarse estimates. May be
        /// given once per run.
        #[arg(long = "initial-pose")]
        initial_poses: Vec<String>,
        /// The map folder to write (`map.json`, layers); a previous map there is
        /// replaced only when the build succeeds.
        #[arg(long)]
        out: PathBuf,
        /// A PARAMS.json with any subset of the tunables.
        #[arg(long)]
        params: Option<PathBuf>,
        /// The largest level accepted, in pixels of its bounding box (default: the
        /// parameter `mosaic.max_level_pixels`, 1e9).
        #[arg(long = "max-level-pixels")]
        max_level_pixels: Option<u64>,
        /// Fit the mine grid through `control.csv` with the scale held at 1 (rotation
        /// and translation only; the parameter `grid.model` = `rigid`).
        #[arg(long = "rigid-grid")]
        rigid_grid: bool,
    },
    /// Measure a map's reference poses (and applied queries) against the centrelines
    /// of the mine plan, in the mine grid: RMSE, signed offsets per level, the
    /// stretches off the plan, and a PNG of the offset along the route beside OUT.
    #[command(
        name = "plan-check",
        after_help = "Example:\n  timtam plan-check /tmp/map --json /tmp/plan-check.json --plan mine.dxf"
    )]
    PlanCheck {
        /// A map folder written by `timtam build`.
        map: PathBuf,
        /// Where to write the check (JSON; the plot `<stem>_offset.png` beside it).
        #[arg(long)]
        json: PathBuf,
        /// The plan (ASCII DXF in the mine grid; default: the survey's `plan.dxf`).
        /// Layer kinds and levels from `<stem>.json` or `plan.json` beside it.
        #[arg(long)]
        plan: Option<PathBuf>,
        /// A `timtam refine` or `timtam eval` JSON whose applied queries to check too.
        #[arg(long)]
        results: Option<PathBuf>,
        /// The gallery's half-width beyond which the route is off the plan (default:
        /// half the widest gallery of the level in `galleries.csv`, else 2.5 m).
        #[arg(long = "half-width-m", value_parser = number_in(0.01, 1000.0, "m"))]
        half_width_m: Option<f64>,
    },
    /// Write a map as an ASCII DXF (R2013) for the mine's planning software:
    /// trajectories, anchors, markers, changes and each level's mapped outline on the
    /// TIMTAM_* layers.
    #[command(
        name = "export-dxf",
        after_help = "Example:\n  timtam export-dxf /tmp/map --out /tmp/map.dxf --grid"
    )]
    ExportDxf {
        /// A map folder written by `timtam build`.
        map: PathBuf,
        /// The `.dxf` file to write.
        #[arg(long)]
        out: PathBuf,
        /// In the mine grid `map.json` records (from the survey's `control.csv`).
        #[arg(long)]
        grid: bool,
    },
    /// What a map folder holds and was built from (surveys with content hashes,
    /// curation, version), and whether the surveys on disk still match it.
    Info {
        /// The map folder (`map.json`).
        map: PathBuf,
    },
    /// Calibrate a map's refinement gate on its own ceiling: reference frames held out
    /// of the mosaic are refined from perturbed poses, and the confidence model is
    /// fitted to them (or the shipped one checked); the result goes into `map.json`.
    #[command(
        after_help = "Example:\n  timtam calibrate /tmp/map assets/sample-survey --json /tmp/gate.json"
    )]
    Calibrate {
        /// The map folder written by `timtam build`.
        map: PathBuf,
        /// The survey the map was built from (its reference frames are held out).
        survey: PathBuf,
        /// Refinement parameters to calibrate for (default: the map's).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Where to write the calibration (JSON; its reliability diagram beside it).
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Refine every query frame's coarse pose against a built map.
    #[command(
        after_help = "Example:\n  timtam refine /tmp/map assets/sample-survey --json /tmp/results.json"
    )]
    Refine {
        /// The map folder written by `timtam build`.
        map: PathBuf,
        /// The survey whose query frames to refine.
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
    #[command(
        after_help = "Example:\n  timtam eval assets/sample-survey --json /tmp/eval.json --coarse wifi"
    )]
    Eval {
        /// The survey (with ground truth on its frames).
        survey: PathBuf,
        /// Where to write the evaluation (JSON; plots are written beside it).
        #[arg(long)]
        json: PathBuf,
        /// A PARAMS.json with any subset of the tunables.
        #[arg(long)]
        params: Option<PathBuf>,
        /// The largest level accepted, in pixels of its bounding box (default: the
        /// parameter `mosaic.max_level_pixels`, 1e9).
        #[arg(long = "max-level-pixels")]
        max_level_pixels: Option<u64>,
        #[command(flatten)]
        coarse: CoarseArgs,
    },
    /// Wi-Fi coarse localisation: every scan's likelihood over the pose-graph nodes.
    Rssi {
        /// The survey (`access_points.csv`, `scans.csv`, the pose graph).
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
        /// The survey whose scans to fit.
        survey: PathBuf,
        /// Write a PARAMS.json holding the fitted model (other sections from --params).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write the whole fit report (JSON).
        #[arg(long)]
        json: Option<PathBuf>,
        /// A PARAMS.json whose other sections the written one keeps.
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Write a Rerun recording: mosaic layers, trajectories, pose graph with RSSI
    /// likelihoods, access points and every query's refinement.
    ExportRrd {
        /// The survey to build, refine and record.
        survey: PathBuf,
        /// The `.rrd` file to write.
        #[arg(long)]
        out: PathBuf,
        /// A PARAMS.json with any subset of the tunables.
        #[arg(long)]
        params: Option<PathBuf>,
        #[command(flatten)]
        coarse: CoarseArgs,
    },
    /// Write anchors, pose-graph nodes and edges, access points (and, with --results,
    /// refinement results) as GeoJSON in the survey's local metric frame: one file of
    /// one geometry type per kind (`OUT/anchors.geojson`, `nodes`, `edges`,
    /// `access_points`, `results`), each feature with its id and level.
    ExportGeojson {
        /// The survey to export.
        survey: PathBuf,
        /// The folder to write the `.geojson` files into.
        #[arg(long)]
        out: PathBuf,
        /// A `timtam refine` or `timtam eval` JSON whose results to include.
        #[arg(long)]
        results: Option<PathBuf>,
        /// In the mine grid, fitted through the survey's `control.csv`.
        #[arg(long)]
        grid: bool,
        /// With --grid: hold the grid's scale at 1.
        #[arg(long = "rigid-grid", requires = "grid")]
        rigid_grid: bool,
    },
    /// Write a built map's layers as GeoTIFFs for GIS (`OUT/LEVEL/mosaic.tif`,
    /// `weight.tif`): the mine's local engineering CRS in metres, nodata 0, and the
    /// validity as the mask GDAL reads.
    #[command(after_help = "Example:\n  timtam export-geotiff /tmp/map --out /tmp/map-gis")]
    ExportGeotiff {
        /// A map folder written by `timtam build`.
        map: PathBuf,
        /// The folder to write into (default: the map folder, beside the PNG layers).
        #[arg(long)]
        out: Option<PathBuf>,
        /// In the mine grid `map.json` records (a rotated geotransform, and a `.tfw`
        /// world file beside each GeoTIFF).
        #[arg(long)]
        grid: bool,
    },
    /// Write the anchored reference trajectory and the pose graph as g2o
    /// (`OUT/trajectory.g2o`, `OUT/pose_graph.g2o`).
    ExportG2o {
        /// The survey to export.
        survey: PathBuf,
        /// The folder to write the `.g2o` files into.
        #[arg(long)]
        out: PathBuf,
    },
    /// Read a g2o pose graph (2-D or 3-D, e.g. a public SLAM dataset) and summarise it.
    ImportG2o {
        /// The `.g2o` file.
        file: PathBuf,
        /// Also write it as timtam `nodes.csv` / `edges.csv` into this folder.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Open the desktop studio on a survey folder or project file (default: what was open last).
    Studio {
        /// A survey folder or a `.timtam.json` project (default: the project or survey open
        /// last, with its autosaved work and view; else the bundled sample).
        path: Option<PathBuf>,
    },
    /// Benchmarks (throughput, memory).
    #[command(subcommand)]
    Bench(BenchCommand),
}

/// The command line's definition (for `--help` and the tests that walk it).
pub fn command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => crate::studio::run(None, default_survey()),
        Some(Command::Studio { path }) => crate::studio::run(path, default_survey()),
        Some(Command::Bench(BenchCommand::Build {
            lengths_m,
            spacing_m,
            max_resident_tiles,
            serial,
            distinct_frames,
            markers,
            registration,
            json,
        })) => bench::build(&bench::BuildBench {
            lengths_m,
            spacing_m,
            max_resident_tiles,
            serial,
            distinct_frames,
            markers,
            registration,
            json,
        }),
        Some(Command::Bench(BenchCommand::Refine {
            survey,
            width_m,
            height_m,
            exhaustive_check,
        })) => {
            let survey = survey.unwrap_or_else(default_survey);
            if exhaustive_check {
                bench::refine_agreement(&survey, width_m, height_m)
            } else {
                bench::refine(&survey, width_m, height_m)
            }
        }
        Some(Command::Bench(BenchCommand::Studio { length_m, frames })) => {
            bench::studio(length_m, frames)
        }
        Some(Command::Bench(BenchCommand::Edit { survey, moves })) => {
            bench::edit(&survey.unwrap_or_else(default_survey), moves)
        }
        Some(Command::Bench(BenchCommand::Stages { frames })) => bench::stages(frames.max(1)),
        Some(Command::Bench(BenchCommand::Markers { frames })) => bench::markers(frames.max(1)),
        Some(Command::Bench(BenchCommand::Register {
            frames,
            spacing_m,
            params,
            lens,
            rounds,
        })) => bench::register(
            frames.max(3),
            spacing_m,
            load_params(params.as_deref())?,
            lens.into(),
            rounds.clamp(1, 1000),
        ),
        Some(Command::Bench(BenchCommand::Import { bag, keyframe_m })) => {
            bag::bench(&bag, keyframe_m)
        }
        Some(Command::Bench(BenchCommand::Poses {
            frames,
            anchor_every,
        })) => bench::poses(frames.max(2), anchor_every),
        Some(Command::Calibrate {
            map,
            survey,
            params,
            json,
        }) => calibrate::calibrate(&map, &survey, params.as_deref(), json.as_deref()),
        Some(Command::Refine {
            map,
            survey,
            json,
            params,
            coarse,
        }) => refine::refine(&map, &survey, &json, params.as_deref(), &coarse),
        Some(Command::Eval {
            survey,
            json,
            params,
            max_level_pixels,
            coarse,
        }) => eval::eval(&survey, &json, params.as_deref(), max_level_pixels, &coarse),
        Some(Command::Build {
            surveys,
            initial_poses,
            out,
            params,
            max_level_pixels,
            rigid_grid,
        }) => match surveys.as_slice() {
            [survey] if initial_poses.is_empty() => build::build(
                survey,
                &out,
                params.as_deref(),
                max_level_pixels,
                rigid_grid,
            ),
            _ => build::build_runs(
                &surveys,
                &initial_poses,
                &out,
                params.as_deref(),
                max_level_pixels,
                rigid_grid,
            ),
        },
        Some(Command::PlanCheck {
            map,
            json,
            plan: plan_file,
            results,
            half_width_m,
        }) => plan::plan_check(
            &map,
            &json,
            plan_file.as_deref(),
            results.as_deref(),
            half_width_m,
        ),
        Some(Command::ExportDxf { map, out, grid }) => plan::export_dxf(&map, &out, grid),
        Some(Command::Rssi {
            survey,
            json,
            params,
        }) => rssi::rssi(&survey, &json, params.as_deref()),
        Some(Command::ExportRrd {
            survey,
            out,
            params,
            coarse,
        }) => export::rrd(&survey, &out, params.as_deref(), &coarse.noise()),
        Some(Command::ExportGeojson {
            survey,
            out,
            results,
            grid,
            rigid_grid,
        }) => export::geojson(
            &survey,
            &out,
            results.as_deref(),
            grid.then_some(if rigid_grid {
                timtam_core::params::GridModel::Rigid
            } else {
                timtam_core::params::GridModel::Similarity
            }),
        ),
        Some(Command::ExportG2o { survey, out }) => export::g2o(&survey, &out),
        Some(Command::ExportGeotiff { map, out, grid }) => {
            export::geotiff(&map, out.as_deref(), grid)
        }
        Some(Command::ImportG2o { file, out }) => export::import_g2o(&file, out.as_deref()),
        Some(Command::RssiFit {
            survey,
            out,
            json,
            params,
        }) => rssi::rssi_fit(&survey, out.as_deref(), json.as_deref(), params.as_deref()),
        Some(Command::Simulate(args)) => simulate::simulate(&args),
        Some(Command::ImportBag(args)) => bag::import(&args),
        Some(Command::Info { map }) => info::info(&map),
    }
}

/// A value parser for a finite number in `lo..=hi`: `nan`, `inf` or an absurd value is
/// refused by the argument's name before anything runs.
pub(crate) fn number_in(
    lo: f64,
    hi: f64,
    unit: &'static str,
) -> impl Fn(&str) -> std::result::Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let shown = timtam_core::error::shorten(text, 24);
        let v: f64 = text
            .trim()
            .parse()
            .map_err(|_| format!("`{shown}` is not a number"))?;
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!(
                "must be a number from {lo} to {hi} {unit}, found `{shown}`"
            ))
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

/// The parameters with `--max-level-pixels` in place of `mosaic.max_level_pixels`.
pub(crate) fn with_level_limit(
    mut params: Params,
    max_level_pixels: Option<u64>,
) -> Result<Params> {
    if let Some(n) = max_level_pixels {
        params.mosaic.max_level_pixels = n;
        if let Err((_, message)) = params.validate() {
            anyhow::bail!("--max-level-pixels: {message}");
        }
    }
    Ok(params)
}

pub(crate) fn load_survey(path: &std::path::Path) -> Result<Survey> {
    let survey =
        Survey::load(path).with_context(|| format!("loading survey {}", path.display()))?;
    for w in &survey.warnings {
        eprintln!("warning: {w}");
    }
    Ok(survey)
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
