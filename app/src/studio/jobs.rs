//! Background jobs: loading a survey, building the mosaic (streaming its tiles as it
//! grows), refining queries, Wi-Fi likelihoods, inspecting one query, exporting. Each
//! runs on its own thread, reports progress through atomics and results through a
//! channel the UI drains every frame without waiting; cancel is a flag the job checks.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use timtam_core::Survey;
use timtam_core::anchors::ReferencePoses;
use timtam_core::mosaic::IncrementalBuild;
use timtam_core::params::Params;
use timtam_core::pipeline::{self, CoarseSource};
use timtam_core::refine::{RefineMap, Refinement};
use timtam_core::survey::{Anchor, SkippedFrame};
use timtam_core::wifi::RssiReport;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobKind {
    Load,
    Build,
    Refine,
    Calibrate,
    Rssi,
    Inspect,
    Export,
    ListBag,
    ImportBag,
}

impl JobKind {
    pub fn label(&self) -> &'static str {
        match self {
            JobKind::Load => "Loading survey",
            JobKind::Build => "Building mosaic",
            JobKind::Refine => "Refining queries",
            JobKind::Calibrate => "Calibrating the gate",
            JobKind::Rssi => "Wi-Fi likelihoods",
            JobKind::Inspect => "Inspecting query",
            JobKind::Export => "Exporting map",
            JobKind::ListBag => "Reading bag topics",
            JobKind::ImportBag => "Importing bag",
        }
    }
}

/// Wakes the UI thread (the egui context's repaint), set once the UI exists.
pub type Waker = Arc<Mutex<Option<Box<dyn Fn() + Send>>>>;

/// A copy of one mosaic tile for display.
pub struct TileUpdate {
    pub level: usize,
    pub key: (i64, i64),
    pub m: Vec<u8>,
    pub v: Vec<u8>,
    pub w: Vec<u16>,
}

/// The inspector's data for one query.
pub struct Inspection {
    pub run: usize,
    pub frame_id: String,
    pub refinement: Refinement,
    pub patches: Option<timtam_core::plots::WorstCase>,
}

/// A finished refinement run.
pub struct RefineOutcome {
    pub results: Vec<pipeline::QueryResult>,
    pub skipped: Vec<SkippedFrame>,
    pub params: Params,
}

/// A finished export: where it went, and what it had to leave out (with reasons).
pub struct Exported {
    pub to: PathBuf,
    pub left_out: Vec<String>,
}

/// A bag's topics, and what was odd about reading them.
pub struct BagListing {
    pub topics: Vec<timtam_core::bag::Topic>,
    pub total_bytes: u64,
    /// Where a bag cut short stops, and the opener's warnings.
    pub warnings: Vec<String>,
}

/// What a job sends back.
pub enum JobMsg {
    Loaded(Box<Result<Survey, String>>),
    /// Start of a build: the reference poses and the levels it builds.
    BuildStarted {
        poses: Arc<ReferencePoses>,
        levels: Vec<Option<String>>,
        tile_px: u32,
        resolution_m: f64,
        total: usize,
    },
    Tiles {
        tiles: Vec<TileUpdate>,
        frames_done: usize,
    },
    Built {
        map: Arc<RefineMap>,
        frames_done: usize,
        skipped: Vec<SkippedFrame>,
        /// The first look at the guessed poses: the job goes on to the registered map.
        preview: bool,
    },
    /// The later runs' surveys a build of several runs read (or why one could not be).
    RunSurveys(Vec<(PathBuf, Result<Arc<Survey>, String>)>),
    /// What became of each run of a map of several runs, and the changes found.
    RunsBuilt(
        Box<(
            Vec<timtam_core::runs::RunOutcome>,
            Vec<timtam_core::runs::Change>,
        )>,
    ),
    Refined(Box<RefineOutcome>),
    /// The map's gate calibrated on its held-out frames (or why it could not be).
    Calibrated(Box<Result<timtam_core::gate::GateCalibration, String>>),
    Rssi(Box<Result<RssiReport, String>>),
    Inspected(Box<Result<Inspection, String>>),
    Exported(Result<Exported, String>),
    BagListed(Box<Result<BagListing, String>>),
    BagImported(Box<Result<(PathBuf, timtam_core::bag::ImportReport), String>>),
    Failed(String),
    Cancelled,
}

/// One running job, as the UI sees it.
pub struct Job {
    pub kind: JobKind,
    pub id: u64,
    pub done: Arc<AtomicUsize>,
    pub total: Arc<AtomicUsize>,
    pub cancel: Arc<AtomicBool>,
    pub started: Instant,
}

impl Job {
    pub fn fraction(&self) -> f32 {
        let total = self.total.load(Ordering::Relaxed);
        if total == 0 {
            0.0
        } else {
            (self.done.load(Ordering::Relaxed) as f32 / total as f32).clamp(0.0, 1.0)
        }
    }
}

/// Running jobs and their channel.
pub struct Jobs {
    tx: Sender<(u64, JobMsg)>,
    rx: Receiver<(u64, JobMsg)>,
    pub running: Vec<Job>,
    next_id: u64,
    /// Wakes the UI when a job reports (set by the studio to the egui context's repaint).
    pub waker: Waker,
    /// Slows builds down per frame (tests of responsiveness; the timeline's playback).
    pub build_throttle: Duration,
    /// Every registration of this session's builds, taken again by a re-solve wherever
    /// its inputs are unchanged (an anchor moved, an edge reviewed, a frame excluded).
    registrations: Arc<timtam_core::register::RegistrationStore>,
}

impl Default for Jobs {
    fn default() -> Self {
        let (tx, rx) = channel();
        Self {
            tx,
            rx,
            running: Vec::new(),
            next_id: 1,
            waker: Arc::new(Mutex::new(None)),
            build_throttle: Duration::ZERO,
            registrations: Default::default(),
        }
    }
}

/// Where a build's reference poses come from.
pub enum PoseSource {
    /// Solved from the anchors and the edge reviews (registering the frames).
    Solve {
        anchors: Vec<Anchor>,
        reviews: timtam_core::anchors::EdgeReviews,
        /// Markers a reviewer left out.
        rejected_markers: std::collections::BTreeSet<u32>,
    },
    /// The poses of the last solve, when nothing they depend on changed (the timeline
    /// rebuilds to frame N without registering every pair again).
    Solved(Arc<ReferencePoses>),
}

/// What a job's thread has to report with.
struct Reporter {
    id: u64,
    tx: Sender<(u64, JobMsg)>,
    done: Arc<AtomicUsize>,
    total: Arc<AtomicUsize>,
    cancel: Arc<AtomicBool>,
    waker: Waker,
}

impl Reporter {
    fn send(&self, msg: JobMsg) {
        // The UI may have gone; nothing to report to then.
        let _ = self.tx.send((self.id, msg));
        self.wake();
    }

    fn wake(&self) {
        if let Ok(w) = self.waker.lock()
            && let Some(w) = w.as_ref()
        {
            w();
        }
    }

    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

impl Jobs {
    /// How many registrations pose solves took from the session's earlier builds
    /// instead of registering again.
    pub fn registrations_remembered(&self) -> usize {
        self.registrations.hits()
    }

    pub fn is_running(&self, kind: JobKind) -> bool {
        self.running.iter().any(|j| j.kind == kind)
    }

    pub fn any_running(&self) -> bool {
        !self.running.is_empty()
    }

    /// Cancels every running job of `kind`.
    pub fn cancel(&mut self, kind: JobKind) {
        for j in self.running.iter().filter(|j| j.kind == kind) {
            j.cancel.store(true, Ordering::Relaxed);
        }
    }

    /// Messages that arrived, without waiting. Messages of jobs cancelled and replaced
    /// are dropped. Finished jobs leave the running list.
    pub fn poll(&mut self) -> Vec<(JobKind, JobMsg)> {
        let mut out = Vec::new();
        while let Ok((id, msg)) = self.rx.try_recv() {
            let Some(pos) = self.running.iter().position(|j| j.id == id) else {
                continue;
            };
            let kind = self.running[pos].kind;
            let finished = !matches!(
                msg,
                JobMsg::Tiles { .. }
                    | JobMsg::BuildStarted { .. }
                    | JobMsg::RunSurveys(_)
                    | JobMsg::RunsBuilt(_)
                    | JobMsg::Built { preview: true, .. }
            );
            if finished {
                self.running.remove(pos);
            }
            out.push((kind, msg));
        }
        out
    }

    fn spawn(&mut self, kind: JobKind, work: impl FnOnce(Reporter) + Send + 'static) {
        // One job of a kind at a time: a new one replaces the old.
        self.cancel(kind);
        self.running.retain(|j| j.kind != kind);
        let id = self.next_id;
        self.next_id += 1;
        let job = Job {
            kind,
            id,
            done: Arc::new(AtomicUsize::new(0)),
            total: Arc::new(AtomicUsize::new(0)),
            cancel: Arc::new(AtomicBool::new(false)),
            started: Instant::now(),
        };
        let reporter = Reporter {
            id,
            tx: self.tx.clone(),
            done: job.done.clone(),
            total: job.total.clone(),
            cancel: job.cancel.clone(),
            waker: self.waker.clone(),
        };
        self.running.push(job);
        let spawned = std::thread::Builder::new()
            .name(format!("timtam {}", kind.label()))
            .spawn(move || work(reporter));
        if let Err(e) = spawned {
            let _ = self
                .tx
                .send((id, JobMsg::Failed(format!("could not start a thread: {e}"))));
        }
    }

    pub fn load(&mut self, path: PathBuf) {
        self.spawn(JobKind::Load, move |r| {
            r.total.store(1, Ordering::Relaxed);
            let result = Survey::load(&path).map_err(|e| e.to_string());
            r.done.store(1, Ordering::Relaxed);
            r.send(JobMsg::Loaded(Box::new(result)));
        });
    }

    /// Lists a bag's topics with their types and counts.
    pub fn list_bag(&mut self, path: PathBuf) {
        self.spawn(JobKind::ListBag, move |r| {
            let result = timtam_core::bag::Bag::open(&path).and_then(|bag| {
                let (topics, end) = bag.topics()?;
                let mut warnings = bag.warnings.clone();
                if let timtam_core::bag::ReadEnd::Truncated { at_byte, why } = end {
                    warnings.push(format!(
                        "the bag is cut short after {at_byte} bytes ({why}): the counts are of what it holds"
                    ));
                }
                Ok(BagListing {
                    topics,
                    total_bytes: bag.total_bytes,
                    warnings,
                })
            });
            r.send(JobMsg::BagListed(Box::new(result.map_err(|e| e.to_string()))));
        });
    }

    /// Imports a bag into the survey folder `out` (replaced whole when it succeeds).
    pub fn import_bag(
        &mut self,
        path: PathBuf,
        options: timtam_core::bag::ImportOptions,
        out: PathBuf,
    ) {
        self.spawn(JobKind::ImportBag, move |r| {
            const STEPS: usize = 1000;
            r.total.store(STEPS, Ordering::Relaxed);
            let result = timtam_core::bag::Bag::open(&path).and_then(|bag| {
                timtam_core::bag::import_bag(
                    &bag,
                    &options,
                    &out,
                    &mut |p| {
                        let done = (p.fraction() * STEPS as f32) as usize;
                        r.done.store(done.min(STEPS), Ordering::Relaxed);
                        r.wake();
                    },
                    &r.cancel,
                )
            });
            match result {
                Err(timtam_core::bag::BagError::Cancelled) => r.send(JobMsg::Cancelled),
                other => r.send(JobMsg::BagImported(Box::new(
                    other.map(|report| (out, report)).map_err(|e| e.to_string()),
                ))),
            }
        });
    }

    /// Solves the reference poses (or takes the ones given) and builds the mosaics,
    /// streaming tiles; stops after `stop_at` frames (the timeline) if given.
    pub fn build(
        &mut self,
        survey: Arc<Survey>,
        poses: PoseSource,
        params: Params,
        stop_at: Option<usize>,
        pace: Option<Arc<AtomicUsize>>,
    ) {
        let throttle = self.build_throttle;
        let registrations = self.registrations.clone();
        self.spawn(JobKind::Build, move |r| {
            r.total.store(0, Ordering::Relaxed);
            let poses = match poses {
                PoseSource::Solved(poses) => poses,
                PoseSource::Solve {
                    anchors,
                    reviews,
                    rejected_markers,
                } => {
                    // A first look: before the registrations of a survey never
                    // registered, its map at the poses odometry and anchors give, which
                    // the registered map then replaces. (Survey marks are found in the
                    // solve: they are searched once, in the full solve.)
                    if stop_at.is_none()
                        && pace.is_none()
                        && params.register.neighbours > 0
                        && registrations.is_empty()
                        && survey.markers.is_empty()
                    {
                        let mut guessing = params.clone();
                        guessing.register.neighbours = 0;
                        let guessed = Arc::new(pipeline::solve_poses(
                            &survey,
                            &anchors,
                            &reviews,
                            &rejected_markers,
                            &guessing,
                            &|_, _, _| {},
                            &r.cancel,
                            None,
                        ));
                        if r.cancelled()
                            || !Self::stream_mosaic(
                                &r, &survey, guessed, &params, None, None, throttle, true,
                            )
                        {
                            if r.cancelled() {
                                r.send(JobMsg::Cancelled);
                            }
                            return;
                        }
                    }
                    Arc::new(pipeline::solve_poses(
                        &survey,
                        &anchors,
                        &reviews,
                        &rejected_markers,
                        &params,
                        &|_stage, done, total| {
                            r.total.store(total, Ordering::Relaxed);
                            r.done.store(done, Ordering::Relaxed);
                        },
                        &r.cancel,
                        Some(&registrations),
                    ))
                }
            };
            if r.cancelled() {
                r.send(JobMsg::Cancelled);
                return;
            }
            Self::stream_mosaic(&r, &survey, poses, &params, stop_at, pace, throttle, false);
        });
    }

    /// Builds the mosaics of `survey` at `poses` step by step, streaming the touched
    /// tiles (no faster than `pace` allows, with `throttle` between steps), then sends
    /// the map; false where it was cancelled or failed (and said so). A `preview` (the
    /// guessed poses' map shown while the registrations run) sends its map without the
    /// frames it skipped, which the build after it reports.
    #[allow(clippy::too_many_arguments)]
    fn stream_mosaic(
        r: &Reporter,
        survey: &Survey,
        poses: Arc<ReferencePoses>,
        params: &Params,
        stop_at: Option<usize>,
        pace: Option<Arc<AtomicUsize>>,
        throttle: Duration,
        preview: bool,
    ) -> bool {
        let mut build = match IncrementalBuild::new(survey, &*poses, &params.mosaic) {
            Ok(build) => build,
            Err(e) => {
                r.send(JobMsg::Failed(format!("building the mosaic: {e}")));
                return false;
            }
        };
        let total = build.total();
        let target = stop_at.unwrap_or(total).min(total);
        r.total.store(target, Ordering::Relaxed);
        r.send(JobMsg::BuildStarted {
            poses,
            levels: build.mosaics.iter().map(|m| m.level.clone()).collect(),
            tile_px: params.mosaic.tile_px,
            resolution_m: params.mosaic.resolution_m,
            total,
        });
        let step = if throttle.is_zero() { 8 } else { 1 };
        let mut dirty: std::collections::BTreeSet<(usize, (i64, i64))> = Default::default();
        let mut last_send = Instant::now();
        while build.done() < target {
            if r.cancelled() {
                r.send(JobMsg::Cancelled);
                return false;
            }
            // A replay goes only as far as the timeline has played (it waits while
            // paused), stepping the same build on.
            let allowed = pace
                .as_ref()
                .map_or(target, |p| p.load(Ordering::Relaxed).min(target));
            if build.done() >= allowed {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            let n = step.min(allowed - build.done());
            let touched = match build.step(n) {
                Ok(t) => t,
                Err(e) => {
                    r.send(JobMsg::Failed(format!("building the mosaic: {e}")));
                    return false;
                }
            };
            let tp = params.mosaic.tile_px as i64;
            for (level, rect) in touched {
                for key in rect.tile_keys(tp) {
                    dirty.insert((level, key));
                }
            }
            r.done.store(build.done(), Ordering::Relaxed);
            if !throttle.is_zero() {
                std::thread::sleep(throttle);
            }
            if last_send.elapsed() > Duration::from_millis(60) || build.done() >= allowed {
                let tiles = match copy_tiles(&mut build.mosaics, std::mem::take(&mut dirty)) {
                    Ok(tiles) => tiles,
                    Err(e) => {
                        r.send(JobMsg::Failed(format!("building the mosaic: {e}")));
                        return false;
                    }
                };
                r.send(JobMsg::Tiles {
                    tiles,
                    frames_done: build.done(),
                });
                last_send = Instant::now();
            }
        }
        let frames_done = build.done();
        let resolution_m = params.mosaic.resolution_m;
        let mut built = build.into_built();
        let skipped = std::mem::take(&mut built.skipped);
        match RefineMap::from_built(&mut built, resolution_m) {
            Ok(map) => {
                r.send(JobMsg::Built {
                    // The survey's `no_match` masks, for the inspector as for a run.
                    map: Arc::new(map.with_no_match(&survey.masks).unwrap_or(map)),
                    frames_done,
                    skipped: if preview { Vec::new() } else { skipped },
                    preview,
                });
                true
            }
            Err(e) => {
                r.send(JobMsg::Failed(format!("reading the mosaic: {e}")));
                false
            }
        }
    }

    /// Builds the map of the survey (with its anchors, edge reviews and rejected
    /// markers) and its later runs (each with what the operator set for it): the runs
    /// registered and merged, then every tile sent at once.
    pub fn build_runs(
        &mut self,
        main: Arc<Survey>,
        (anchors, edge_reviews, rejected_markers): (
            Vec<Anchor>,
            timtam_core::anchors::EdgeReviews,
            std::collections::BTreeSet<u32>,
        ),
        runs: Vec<(Option<Arc<Survey>>, super::project::MapRun)>,
        params: Params,
    ) {
        self.spawn(JobKind::Build, move |r| {
            // The runs' surveys not read yet are read here, and sent back to be kept.
            let mut read = Vec::new();
            let runs: Vec<(Arc<Survey>, super::project::MapRun)> = runs
                .into_iter()
                .filter_map(|(survey, run)| match survey {
                    Some(s) => Some((s, run)),
                    None => {
                        let loaded = Survey::load(&run.survey)
                            .map(Arc::new)
                            .map_err(|e| e.to_string());
                        read.push((run.survey.clone(), loaded.clone()));
                        loaded.ok().map(|s| (s, run))
                    }
                })
                .collect();
            if !read.is_empty() {
                r.send(JobMsg::RunSurveys(read));
            }
            use timtam_core::runs::{InitialPose, RunInput, build_runs_in_memory};
            let mut inputs = vec![RunInput {
                anchors,
                edge_reviews,
                rejected_markers,
                ..RunInput::of(&main)
            }];
            for (survey, run) in &runs {
                inputs.push(RunInput {
                    initial_pose: run.initial_pose.as_ref().map(|(frame_id, p)| InitialPose {
                        frame_id: frame_id.clone(),
                        world_from_vehicle: timtam_core::Pose2::new(p[0], p[1], p[2]),
                    }),
                    rejected_automatic: run.rejected_automatic.clone(),
                    ..RunInput::of(survey)
                });
            }
            let built = build_runs_in_memory(
                &inputs,
                &params,
                &mut |p| {
                    r.total.store(p.total, Ordering::Relaxed);
                    r.done.store(p.done, Ordering::Relaxed);
                },
                &r.cancel,
            );
            let mut b = match built {
                Ok(b) => b,
                Err(pipeline::JobError::Build(timtam_core::mosaic::BuildError::Cancelled)) => {
                    return r.send(JobMsg::Cancelled);
                }
                Err(e) => return r.send(JobMsg::Failed(format!("building the map of runs: {e}"))),
            };
            let Some(poses) = b.runs.first().and_then(|run| run.poses.clone()) else {
                return r.send(JobMsg::Failed(
                    "the survey itself could not be placed".into(),
                ));
            };
            let total = b.built.frames_used;
            r.send(JobMsg::BuildStarted {
                poses: Arc::new(poses),
                levels: b.built.levels.iter().map(|m| m.level.clone()).collect(),
                tile_px: params.mosaic.tile_px,
                resolution_m: params.mosaic.resolution_m,
                total,
            });
            let keys = b
                .built
                .levels
                .iter()
                .enumerate()
                .flat_map(|(i, m)| m.tiles.keys().into_iter().map(move |k| (i, k)))
                .collect();
            match copy_tiles(&mut b.built.levels, keys) {
                Ok(tiles) => r.send(JobMsg::Tiles {
                    tiles,
                    frames_done: total,
                }),
                Err(e) => return r.send(JobMsg::Failed(format!("building the map of runs: {e}"))),
            }
            r.send(JobMsg::RunsBuilt(Box::new((b.runs, b.changes))));
            let skipped = std::mem::take(&mut b.built.skipped);
            match RefineMap::from_built(&mut b.built, params.mosaic.resolution_m) {
                Ok(map) => r.send(JobMsg::Built {
                    map: Arc::new(map.with_no_match(&main.masks).unwrap_or(map)),
                    frames_done: total,
                    skipped,
                    preview: false,
                }),
                Err(e) => r.send(JobMsg::Failed(format!("reading the mosaic: {e}"))),
            }
        });
    }

    /// Refines every query; `initial_poses` replace the survey's coarse estimates.
    pub fn refine(
        &mut self,
        survey: Arc<Survey>,
        map: Arc<RefineMap>,
        params: Params,
        initial_poses: std::collections::BTreeMap<String, timtam_core::Pose2>,
    ) {
        self.spawn(JobKind::Refine, move |r| {
            let survey = survey.with_coarse_poses(&initial_poses);
            let noise = timtam_core::evaluate::CoarseNoise::default();
            let done = r.done.clone();
            let total = r.total.clone();
            let out = pipeline::refine_queries(
                &survey,
                &map,
                &params,
                &CoarseSource::Survey(&noise, Default::default()),
                &|d, t| {
                    done.store(d, Ordering::Relaxed);
                    total.store(t, Ordering::Relaxed);
                },
                &r.cancel,
            );
            match out {
                Ok((results, skipped)) => r.send(JobMsg::Refined(Box::new(RefineOutcome {
                    results,
                    skipped,
                    params,
                }))),
                Err(_) if r.cancelled() => r.send(JobMsg::Cancelled),
                Err(e) => r.send(JobMsg::Failed(format!("refining: {e}"))),
            }
        });
    }

    /// Calibrates the map's gate: reference frames held out of the mosaic in turn,
    /// refined from perturbed poses (see `pipeline::calibrate`).
    pub fn calibrate(&mut self, survey: Arc<Survey>, poses: Arc<ReferencePoses>, params: Params) {
        self.spawn(JobKind::Calibrate, move |r| {
            let done = r.done.clone();
            let total = r.total.clone();
            let out = pipeline::calibrate::calibrate_gate(
                &survey,
                &poses.world_from_vehicle,
                &poses.relief,
                &params,
                &Default::default(),
                &|d, t| {
                    done.store(d, Ordering::Relaxed);
                    total.store(t, Ordering::Relaxed);
                },
                &r.cancel,
            );
            match out {
                Ok(gate) => r.send(JobMsg::Calibrated(Box::new(Ok(gate)))),
                Err(_) if r.cancelled() => r.send(JobMsg::Cancelled),
                Err(e) => r.send(JobMsg::Calibrated(Box::new(Err(e.to_string())))),
            }
        });
    }

    pub fn rssi(&mut self, survey: Arc<Survey>, params: Params) {
        self.spawn(JobKind::Rssi, move |r| {
            let result = timtam_core::wifi::localise_survey(&survey, &params.wifi)
                .map_err(|e| e.to_string());
            r.send(JobMsg::Rssi(Box::new(result)));
        });
    }

    pub fn inspect(
        &mut self,
        survey: Arc<Survey>,
        map: Arc<RefineMap>,
        params: Params,
        run: usize,
        result: pipeline::QueryResult,
    ) {
        self.spawn(JobKind::Inspect, move |r| {
            let out = (|| {
                let refinement = pipeline::refine_again(&survey, &map, &params, &result)?;
                let patches = pipeline::best_fit_patches(&survey, &map, &params, &result);
                Ok(Inspection {
                    run,
                    frame_id: result.frame_id.clone(),
                    refinement,
                    patches,
                })
            })();
            r.send(JobMsg::Inspected(Box::new(out)));
        });
    }

    /// Records the survey for Rerun: to an `.rrd` file, or streamed to a running viewer.
    pub fn export_rrd(
        &mut self,
        survey: Arc<Survey>,
        params: Params,
        anchors: Vec<Anchor>,
        out: Option<PathBuf>,
    ) {
        self.spawn(JobKind::Export, move |r| {
            let survey = survey.with_anchors(anchors);
            r.total.store(1, Ordering::Relaxed);
            let noise = timtam_core::evaluate::CoarseNoise::default();
            let sink = match &out {
                Some(path) => timtam_core::export::rerun::Sink::File(path),
                None => timtam_core::export::rerun::Sink::Viewer,
            };
            let result = timtam_core::export::rerun::export_survey(
                &survey, &params, &noise, sink, &r.cancel,
            );
            r.done.store(1, Ordering::Relaxed);
            match result {
                Ok(summary) => r.send(JobMsg::Exported(Ok(Exported {
                    to: out.unwrap_or_else(|| PathBuf::from("the Rerun viewer")),
                    left_out: summary.left_out,
                }))),
                Err(_) if r.cancelled() => r.send(JobMsg::Cancelled),
                Err(e) => r.send(JobMsg::Exported(Err(e.to_string()))),
            }
        });
    }

    /// Writes the map folder (layers with world files) for the current anchors.
    pub fn export(
        &mut self,
        survey: Arc<Survey>,
        params: Params,
        anchors: Vec<Anchor>,
        out: PathBuf,
    ) {
        self.spawn(JobKind::Export, move |r| {
            let survey = survey.with_anchors(anchors);
            let done = r.done.clone();
            let total = r.total.clone();
            let result = pipeline::build_map(
                &survey,
                &params,
                &out,
                &mut |p| {
                    done.store(p.done, Ordering::Relaxed);
                    total.store(p.total, Ordering::Relaxed);
                },
                &r.cancel,
            );
            match result {
                Ok(_) => r.send(JobMsg::Exported(Ok(Exported {
                    to: out,
                    left_out: Vec::new(),
                }))),
                Err(_) if r.cancelled() => r.send(JobMsg::Cancelled),
                Err(e) => r.send(JobMsg::Exported(Err(e.to_string()))),
            }
        });
    }
}

/// Copies of the tiles `keys` names; an error names the tile that could not be read
/// back (a spilled tile whose file went).
fn copy_tiles(
    mosaics: &mut [timtam_core::mosaic::LevelMosaic],
    keys: std::collections::BTreeSet<(usize, (i64, i64))>,
) -> Result<Vec<TileUpdate>, String> {
    let mut out = Vec::new();
    for (level, key) in keys {
        let Some(mosaic) = mosaics.get_mut(level) else {
            continue;
        };
        let tile = mosaic
            .tiles
            .get(key)
            .map_err(|e| format!("reading tile {key:?} of level {level}: {e}"))?;
        if let Some(tile) = tile {
            let (m, v, w) = tile.layers();
            out.push(TileUpdate {
                level,
                key,
                m: m.to_vec(),
                v: v.to_vec(),
                w: w.to_vec(),
            });
        }
    }
    Ok(out)
}
