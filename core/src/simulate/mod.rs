//! A deterministic survey simulator: a two-level mine with a junction and a ramp, a
//! procedural (or photographic) ceiling, a mapping run and a later query run rendered
//! through the camera model, drifting odometry, anchors, coarse estimates, Wi-Fi scans
//! and a pose graph. The same seed gives the same bytes.

pub mod ceiling;
mod config;
mod frames;
pub mod later;
pub mod markers;
pub mod mine;
mod noise;
mod noise_simd;
pub mod render;
mod wifi;

use crate::camera::{Camera, Intrinsics, Lens};

use crate::geometry::Pose2;
use crate::rng::Rng;
use crate::survey::{Anchor, AnchorPose, Frame, Manifest, Role, SurveyData};
use ceiling::{Ceiling, PhotoTexture};
pub use config::{
    DEFAULT_ANCHOR_SIGMA_M, ImageFormat, SLIP_STRETCH, SimConfig, SimLens, SimTruth, read_truth,
    survey_name,
};
use frames::{Capture, RenderJob, push_frames, render_frames, write_tables};
use mine::{Leg, Mine, PathSample, Wander};
use rayon::prelude::*;
use render::{Cable, Exposure, RayTable, Scene};
use std::path::Path;

/// Error of a simulation: bad configuration or a failed write.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Format(#[from] crate::error::FormatError),
}

/// The level's ceiling: a seed of its own per level, or the photo.
pub fn level_ceiling(config: &SimConfig, level: &str, photo: Option<PhotoTexture>) -> Ceiling {
    let salt = level
        .bytes()
        .fold(0u64, |h, b| h.wrapping_mul(131).wrapping_add(b as u64));
    Ceiling::new(
        crate::rng::mix(config.seed ^ salt.wrapping_mul(0x9e37)),
        photo,
    )
    .with_relief(config.ceiling_relief_m)
    .with_rock(config.ceiling_rock_m)
}

/// Loads the `--texture` photograph, if any.
pub fn load_photo(config: &SimConfig) -> Result<Option<PhotoTexture>, SimError> {
    let Some(path) = &config.texture else {
        return Ok(None);
    };
    let image = crate::imageio::load_gray(path).map_err(SimError::Config)?;
    if image.width < 8 || image.height < 8 {
        return Err(SimError::Config(format!(
            "texture {} is too small ({}x{})",
            path.display(),
            image.width,
            image.height
        )));
    }
    let metres_per_pixel = config
        .texture_metres_per_pixel
        .unwrap_or(6.0 / image.width.min(image.height) as f64);
    Ok(Some(PhotoTexture::new(image, metres_per_pixel)))
}

/// The simulated cameras.
pub fn cameras(config: &SimConfig) -> Vec<Camera> {
    let lens = match config.lens {
        SimLens::Pinhole => Lens::Pinhole([-0.2, 0.05, 0.0005, -0.0003, 0.0]),
        SimLens::Fisheye => Lens::Fisheye([0.04, -0.012, 0.003, -0.0008]),
        SimLens::Wide => Lens::Pinhole([-0.28, 0.07, 0.0005, -0.0003, 0.0]),
    };
    let f = match config.lens {
        SimLens::Pinhole => 300.0,
        SimLens::Fisheye => 270.0,
        SimLens::Wide => 220.0,
    };
    let intrinsics = Intrinsics::new(640, 480, f, f, 319.5, 239.5, lens);
    let mounts: Vec<(&str, Pose2)> = if config.cameras >= 3 {
        vec![
            ("cam_l", Pose2::new(0.2, 1.0, 0.12)),
            ("cam_m", Pose2::new(0.0, 0.0, 0.0)),
            ("cam_r", Pose2::new(0.2, -1.0, -0.12)),
        ]
    } else {
        vec![("cam_m", Pose2::new(0.0, 0.0, 0.0))]
    };
    mounts
        .into_iter()
        .map(|(id, mount)| Camera {
            id: id.to_string(),
            intrinsics: intrinsics.clone(),
            vehicle_from_camera: mount,
            ceiling_distance_m: 2.5,
        })
        .collect()
}

struct Run {
    samples: Vec<PathSample>,
    poses: Vec<Pose2>,
    odom: Vec<Pose2>,
    times: Vec<f64>,
}

const DS: f64 = 0.05;

/// A vehicle's speed along its way: `mean` m/s, varied by the fraction `variation`
/// over 8 and 21 m of the way (phases drawn from `phase`), never below a tenth of it.
pub(super) struct Speed {
    mean: f64,
    variation: f64,
    phase: [f64; 2],
}

impl Speed {
    pub(super) fn steady(mean: f64) -> Speed {
        Speed {
            mean,
            variation: 0.0,
            phase: [0.0; 2],
        }
    }

    fn at(&self, s: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let wave = 0.6 * (tau * s / 8.0 + self.phase[0]).sin()
            + 0.4 * (tau * s / 21.0 + self.phase[1]).sin();
        (self.mean * (1.0 + self.variation * wave)).max(0.1 * self.mean)
    }

    /// The times the vehicle passes each of `samples`, from `t0`: at a steady speed
    /// `t0 + s / mean`, else the integral of `ds / speed`.
    fn times(&self, samples: &[PathSample], t0: f64) -> Vec<f64> {
        if self.variation == 0.0 {
            return samples.iter().map(|p| t0 + p.s / self.mean).collect();
        }
        let first = samples.first().map_or(0.0, |p| p.s);
        let (mut t, mut last) = (t0 + first / self.mean, first);
        let mut out = Vec::with_capacity(samples.len());
        for p in samples {
            t += (p.s - last) / self.at(0.5 * (p.s + last));
            last = p.s;
            out.push(t);
        }
        out
    }
}

/// The query vehicle's speed: 2.5 m/s, varied by `config.query_speed_variation` with
/// phases drawn from the stream `key` of the seed (none drawn when steady, so that a
/// steady survey keeps its bytes).
pub(super) fn query_speed(config: &SimConfig, key: u64) -> Speed {
    if config.query_speed_variation > 0.0 {
        let mut rng = Rng::derive(config.seed, key);
        Speed {
            mean: 2.5,
            variation: config.query_speed_variation,
            phase: [
                rng.range(0.0, std::f64::consts::TAU),
                rng.range(0.0, std::f64::consts::TAU),
            ],
        }
    } else {
        Speed::steady(2.5)
    }
}

fn drive(
    legs: &[Leg],
    wander: &Wander,
    speed: &Speed,
    t0: f64,
    odo: (f64, f64),
    slip: Option<std::ops::Range<f64>>,
    rng: &mut Rng,
) -> Run {
    let samples = mine::resample(legs, DS);
    let poses = mine::vehicle_poses(&samples, wander);
    // Odometry: integrate measured increments (scale error, gyro bias, noise) from the origin.
    let (scale_error, gyro_bias) = odo;
    let mut odom = Vec::with_capacity(poses.len());
    let mut current = Pose2::IDENTITY;
    odom.push(current);
    for (k, w) in poses.windows(2).enumerate() {
        let truth = w[0].between(&w[1]);
        let dist = truth.x.hypot(truth.y);
        let along = samples.get(k).map(|s| s.s).unwrap_or(0.0);
        let wheel = match &slip {
            Some(stretch) if stretch.contains(&along) => SLIP_STRETCH.2,
            _ => 1.0,
        };
        let measured = Pose2::new(
            truth.x * wheel * (1.0 + scale_error) + rng.gauss(0.0003),
            truth.y * wheel + rng.gauss(0.0002),
            truth.theta + gyro_bias * dist + rng.gauss(0.0001),
        );
        current = current * measured;
        odom.push(current);
    }
    let times = speed.times(&samples, t0);
    Run {
        samples,
        poses,
        odom,
        times,
    }
}

struct Shot {
    run_sample: usize,
    role: Role,
}

fn shots(
    run: &Run,
    legs: &[Leg],
    spacing: f64,
    role: Role,
    jitter: f64,
    rng: &mut Rng,
) -> Vec<Shot> {
    let mut out = Vec::new();
    let mut next_s = 0.0;
    for (i, sample) in run.samples.iter().enumerate() {
        if !legs[sample.leg].capture {
            continue;
        }
        if sample.s + 1e-9 >= next_s {
            out.push(Shot {
                run_sample: i,
                role,
            });
            next_s = sample.s + spacing + rng.range(-jitter, jitter);
        }
    }
    out
}

/// Simulates a survey and writes it to `out`. Returns the survey content written.
pub fn simulate(config: &SimConfig, out: &Path) -> Result<SurveyData, SimError> {
    simulate_with_progress(config, out, &|_, _| {})
}

/// [`simulate`] with a progress callback `(frames_done, frames_total)`.
pub fn simulate_with_progress(
    config: &SimConfig,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SurveyData, SimError> {
    if !(config.length_m >= 20.0 && config.length_m <= 20_000.0) {
        return Err(SimError::Config(format!(
            "length must be between 20 m and 20 km, got {} m",
            config.length_m
        )));
    }
    if !(config.reference_spacing_m > 0.01 && config.query_spacing_m > 0.01) {
        return Err(SimError::Config("frame spacings must be above 1 cm".into()));
    }
    if let Some(spacing) = config.marker_spacing_m
        && !(spacing >= 4.0 * config.marker_size_m && spacing <= 1e4)
    {
        return Err(SimError::Config(format!(
            "marker spacing must be at least four marker sizes ({} m), got {spacing} m",
            4.0 * config.marker_size_m
        )));
    }
    if !(config.marker_size_m >= 0.05 && config.marker_size_m <= 2.0) {
        return Err(SimError::Config(format!(
            "marker size must be 0.05 to 2 m, got {} m",
            config.marker_size_m
        )));
    }
    if !(1..=52).contains(&config.day) {
        return Err(SimError::Config(format!(
            "the day must be 1 (the first run) to 52 (a year of weekly runs), got {}",
            config.day
        )));
    }
    if !(1..=100).contains(&config.jpeg_quality) {
        return Err(SimError::Config(format!(
            "JPEG quality must be 1 to 100, got {}",
            config.jpeg_quality
        )));
    }
    if config
        .coarse_sigma
        .iter()
        .any(|s| !(s.is_finite() && *s >= 0.0))
    {
        return Err(SimError::Config(
            "coarse sigmas must be non-negative".into(),
        ));
    }
    if !(config.ceiling_relief_m.is_finite() && (0.0..=0.5).contains(&config.ceiling_relief_m)) {
        return Err(SimError::Config(format!(
            "the ceiling's relief must be between 0 and 0.5 m, not {}",
            config.ceiling_relief_m
        )));
    }
    if !(config.ceiling_rock_m.is_finite() && (0.0..=0.3).contains(&config.ceiling_rock_m)) {
        return Err(SimError::Config(format!(
            "the rock back's standard deviation must be between 0 and 0.3 m, not {}",
            config.ceiling_rock_m
        )));
    }
    if !(config.query_speed_variation.is_finite()
        && (0.0..=0.9).contains(&config.query_speed_variation))
    {
        return Err(SimError::Config(format!(
            "the query speed's variation must be between 0 and 0.9, not {}",
            config.query_speed_variation
        )));
    }
    if !(config.anchor_sigma_m.is_finite() && (0.0..=1.0).contains(&config.anchor_sigma_m)) {
        return Err(SimError::Config(format!(
            "the anchors' noise must be between 0 and 1 m, not {}",
            config.anchor_sigma_m
        )));
    }
    let photo = load_photo(config)?;
    check_output(out)?;
    // The survey is written whole into a staging folder that then replaces `out`: a
    // simulation that fails or is killed leaves the survey that was there as it was.
    let transaction = crate::io::FolderTransaction::begin(out)?;
    let data = if config.day >= 2 {
        later::simulate_later(config, photo, transaction.path(), progress)?
    } else {
        simulate_into(config, photo, transaction.path(), progress)?
    };
    transaction.carry_over(|name| !SIMULATED_ENTRIES.contains(&name))?;
    transaction.commit()?;
    Ok(data)
}

/// What a simulation writes in its folder (anything else there is the user's, kept).
const SIMULATED_ENTRIES: [&str; 11] = [
    "survey.json",
    "markers.csv",
    "frames.csv",
    "anchors.csv",
    "galleries.csv",
    "access_points.csv",
    "rssi.csv",
    "nodes.csv",
    "edges.csv",
    "simulation.json",
    "images",
];

/// The simulation, written into the (empty) folder `out`.
fn simulate_into(
    config: &SimConfig,
    photo: Option<PhotoTexture>,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SurveyData, SimError> {
    let mine = Mine::new(config.length_m);
    let mut rng = Rng::derive(config.seed, 1);
    let truth = SimTruth {
        config: config.clone(),
        rssi_d0_dbm: -38.0,
        eta: 2.3,
        sigma_db: 4.0,
        // About 1.5 % either way, as a real wheel's (tyre wear, pressure, load).
        odometry_scale_error: rng.range(0.01, 0.02) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
        gyro_bias_rad_per_m: rng.range(-1.0, 1.0) * 0.02f64.to_radians(),
        changed_patch: None,
        changed_level: None,
        extension_x: None,
    };
    let cams = cameras(config);
    let odo = (truth.odometry_scale_error, truth.gyro_bias_rad_per_m);

    let mapping_legs = mine.mapping_legs();
    let query_legs = mine.query_legs();
    let map_wander = Wander {
        offset_m: 0.25,
        amplitude_m: 0.12,
        wavelength_m: 17.0,
        phase: rng.range(0.0, std::f64::consts::TAU),
        yaw_jitter_rad: 0.6f64.to_radians(),
        yaw_seed: rng.next_u64() as u32,
    };
    let query_wander = Wander {
        offset_m: -0.3,
        amplitude_m: 0.2,
        wavelength_m: 11.0,
        phase: rng.range(0.0, std::f64::consts::TAU),
        yaw_jitter_rad: 1.2f64.to_radians(),
        yaw_seed: rng.next_u64() as u32,
    };
    let mut odo_rng = Rng::derive(config.seed, 2);
    let slip = config
        .slip
        .then_some(SLIP_STRETCH.0 * config.length_m..SLIP_STRETCH.1 * config.length_m);
    let mapping = drive(
        &mapping_legs,
        &map_wander,
        &Speed::steady(1.2),
        0.0,
        odo,
        slip,
        &mut odo_rng,
    );
    let query_speed = query_speed(config, 8);
    let query = drive(
        &query_legs,
        &query_wander,
        &query_speed,
        86_400.0,
        odo,
        None,
        &mut odo_rng,
    );
    let mut shot_rng = Rng::derive(config.seed, 3);
    let ref_shots = shots(
        &mapping,
        &mapping_legs,
        config.reference_spacing_m,
        Role::Reference,
        0.0,
        &mut shot_rng,
    );
    let query_shots = shots(
        &query,
        &query_legs,
        config.query_spacing_m,
        Role::Query,
        0.3 * config.query_spacing_m,
        &mut shot_rng,
    );

    // Frames (one per camera per shot) with their poses.
    let mut frames: Vec<Frame> = Vec::new();
    let mut coarse_rng = Rng::derive(config.seed, 4);
    let mut jobs: Vec<RenderJob> = Vec::new();
    for (run, legs, list, coarse) in [
        (&mapping, &mapping_legs, &ref_shots, None),
        (&query, &query_legs, &query_shots, Some(config.coarse_sigma)),
    ] {
        push_frames(
            &mut frames,
            &mut jobs,
            &Capture {
                run,
                legs,
                shots: list,
                coarse_sigma: coarse,
                first_index: 0,
                id_prefix: "",
            },
            &cams,
            config,
            &mut coarse_rng,
        );
    }

    // Anchors on reference frames of the middle camera: the ends of every mapped
    // gallery and the middle of the long ones; some are heading-free, one lives in
    // frames.csv as a surveyed pose.
    let mut anchor_rng = Rng::derive(config.seed, 5);
    let sigma_m = config.anchor_sigma_m;
    let sigma_rad = 0.1f64.to_radians() * (sigma_m / DEFAULT_ANCHOR_SIGMA_M);
    let mut anchors = Vec::new();
    let central = cams.iter().position(|c| c.id == "cam_m").unwrap_or(0);
    let mut leg_frames: Vec<Vec<usize>> = vec![Vec::new(); mapping_legs.len()];
    for (fi, f) in frames.iter().enumerate() {
        if f.role == Role::Reference && f.camera == central {
            let k: usize = f.frame_id[1..6].parse().unwrap_or(0);
            leg_frames[mapping.samples[ref_shots[k].run_sample].leg].push(fi);
        }
    }
    let captured: Vec<&Vec<usize>> = leg_frames.iter().filter(|v| !v.is_empty()).collect();
    let n_legs = captured.len();
    for (li, list) in captured.into_iter().enumerate() {
        let mut picks = vec![(list[0], true), (list[list.len() - 1], li % 2 == 0)];
        if list.len() > 60 {
            picks.push((list[list.len() / 2], false));
        }
        for (pi, (fi, with_heading)) in picks.into_iter().enumerate() {
            let Some(gt) = frames[fi].gt else { continue };
            let pose = AnchorPose {
                x: round_to(gt.x + anchor_rng.gauss(sigma_m), 1e-4),
                y: round_to(gt.y + anchor_rng.gauss(sigma_m), 1e-4),
                theta: with_heading.then(|| round_to(gt.theta + anchor_rng.gauss(sigma_rad), 1e-5)),
            };
            if li + 1 == n_legs && pi == 1 {
                frames[fi].surveyed = Some(pose);
            } else {
                anchors.push(Anchor {
                    sigma: None,
                    frame_id: frames[fi].frame_id.clone(),
                    pose,
                });
            }
        }
    }

    if !config.anchors {
        anchors.clear();
        for f in frames.iter_mut() {
            f.surveyed = None;
        }
    }
    let (tags, markers) = match config.marker_spacing_m {
        Some(spacing) => markers::place(
            &frames,
            &leg_frames,
            spacing,
            config.marker_size_m,
            &mut Rng::derive(config.seed, 7),
        ),
        None => (Vec::new(), Vec::new()),
    };

    // Wi-Fi and pose graph.
    let mut wifi_rng = Rng::derive(config.seed, 6);
    let wifi = wifi::simulate(
        &mine,
        &[(&mapping, &mapping_legs), (&query, &query_legs)],
        &truth,
        &mut wifi_rng,
    );

    let data = SurveyData {
        manifest: Manifest {
            name: survey_name(config),
            cameras: cams.clone(),
        },
        frames,
        anchors,
        access_points: wifi.access_points,
        galleries: wifi.galleries,
        scans: wifi.scans,
        graph: Some(wifi.graph),
        markers,
        ..Default::default()
    };
    write_tables(out, &data, &truth)?;

    if !config.render_images {
        return Ok(data);
    }
    let ceilings: Vec<(&str, Ceiling)> = [mine::LEVEL_UPPER, mine::LEVEL_LOWER]
        .into_iter()
        .map(|level| {
            let on_level = tags
                .iter()
                .filter(|(l, _)| l == level)
                .map(|(_, t)| t.clone())
                .collect();
            (
                level,
                level_ceiling(config, level, photo.clone()).with_tags(on_level),
            )
        })
        .collect();
    let scenes: Vec<(&str, Scene)> = ceilings
        .iter()
        .map(|(level, ceiling)| (*level, level_scene(&mine, level, ceiling)))
        .collect();
    let exposures = [mapping_exposure(), query_exposure()];
    render_frames(
        config, &cams, &data, &jobs, &scenes, &exposures, out, progress,
    )?;
    Ok(data)
}

/// Rounds to a decimal step (1e-3, 1e-5, ...) so the CSV shows short numbers.
fn round_to(v: f64, step: f64) -> f64 {
    let decimals = (-step.log10()).round().max(0.0) as usize;
    format!("{v:.decimals$}").parse().unwrap_or(v)
}

fn round_pose(p: Pose2) -> Pose2 {
    Pose2::new(
        round_to(p.x, 1e-5),
        round_to(p.y, 1e-5),
        round_to(p.theta, 1e-6),
    )
}

/// Refuses to write into a non-empty folder that is not a survey.
fn check_output(out: &Path) -> Result<(), SimError> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    let non_empty = entries.flatten().next().is_some();
    if non_empty && !out.join("survey.json").exists() {
        return Err(SimError::Config(format!(
            "{} is not empty and holds no survey: choose an empty or new folder",
            out.display()
        )));
    }
    Ok(())
}

/// What the renderer needs of one level: its ceiling, galleries and their cable runs.
fn level_scene<'a>(mine: &'a Mine, level: &'a str, ceiling: &'a Ceiling) -> Scene<'a> {
    let galleries: Vec<_> = mine.level_galleries(level).collect();
    let cables = galleries
        .iter()
        .map(|g| Cable {
            gallery: (*g).clone(),
            lateral_m: 1.5,
            depth_m: 0.3,
            radius_m: 0.015,
        })
        .collect();
    Scene {
        ceiling,
        galleries,
        cables,
    }
}

/// Lighting and sensor of the mapping run.
fn mapping_exposure() -> Exposure {
    Exposure {
        lamp_in_vehicle: [0.6, -0.3],
        lamp_drop_m: 0.3,
        gain: 1.6,
        central_rows_dark: 0.35,
        read_noise_dn: 2.0,
        shot_noise: 0.12,
        flicker: 0.03,
    }
}

/// Lighting and sensor of the later query run: another lamp position, exposure and noise.
fn query_exposure() -> Exposure {
    Exposure {
        lamp_in_vehicle: [-0.4, 0.35],
        lamp_drop_m: 0.5,
        gain: 1.25,
        central_rows_dark: 0.2,
        read_noise_dn: 2.5,
        shot_noise: 0.18,
        flicker: 0.05,
    }
}

/// Renders `count` reference frames of the default camera along the upper drift of a
/// 60 m mine, in memory: realistic pixels for benchmarks that must not touch the disk.
pub fn render_drift_frames(
    seed: u64,
    count: usize,
    spacing_m: f64,
) -> (Camera, Vec<crate::imageio::GrayImage>) {
    render_drift_frames_with_tags(seed, count, spacing_m, Vec::new())
}

/// [`render_drift_frames`] with survey marks painted on the ceiling.
pub fn render_drift_frames_with_tags(
    seed: u64,
    count: usize,
    spacing_m: f64,
    tags: Vec<markers::PaintedTag>,
) -> (Camera, Vec<crate::imageio::GrayImage>) {
    let config = SimConfig {
        seed,
        ..SimConfig::default()
    };
    render_drift_frames_of(&config, count, spacing_m, tags)
}

/// [`render_drift_frames_with_tags`] of the simulation `config` (its seed, lens and
/// ceiling relief).
pub fn render_drift_frames_of(
    config: &SimConfig,
    count: usize,
    spacing_m: f64,
    tags: Vec<markers::PaintedTag>,
) -> (Camera, Vec<crate::imageio::GrayImage>) {
    let seed = config.seed;
    let camera = cameras(config).remove(0);
    let mine = Mine::new(60.0);
    let ceiling = level_ceiling(config, mine::LEVEL_UPPER, None).with_tags(tags);
    let scene = level_scene(&mine, mine::LEVEL_UPPER, &ceiling);
    let rays = RayTable::new(&camera);
    let exposure = mapping_exposure();
    let frames = (0..count)
        .into_par_iter()
        .map(|i| {
            let pose = Pose2::new(3.0 + i as f64 * spacing_m, 0.2, 0.0);
            let mut rng = Rng::derive(seed, 5000 + i as u64);
            let pixels = render::render_frame(&camera, &rays, &scene, &pose, &exposure, &mut rng);
            crate::imageio::GrayImage::from_u8(
                camera.intrinsics.width,
                camera.intrinsics.height,
                &pixels,
            )
        })
        .collect();
    (camera, frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_varied_speed_stays_in_its_band_and_a_steady_one_keeps_its_times() {
        let samples: Vec<PathSample> = (0..2000)
            .map(|k| PathSample {
                s: k as f64 * DS,
                centre: [k as f64 * DS, 0.0],
                heading: 0.0,
                leg: 0,
                floor_z: 0.0,
            })
            .collect();
        let steady = Speed::steady(2.5).times(&samples, 10.0);
        assert!(
            samples
                .iter()
                .zip(&steady)
                .all(|(p, &t)| t == 10.0 + p.s / 2.5)
        );
        let config = SimConfig {
            query_speed_variation: 0.5,
            ..SimConfig::default()
        };
        let varied = query_speed(&config, 8);
        let times = varied.times(&samples, 10.0);
        let speeds: Vec<f64> = times.windows(2).map(|w| DS / (w[1] - w[0])).collect();
        let (lo, hi) = speeds
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        // Between 1.25 and 3.75 m/s, and most of that band used over 100 m.
        assert!(lo >= 1.25 - 1e-9 && hi <= 3.75 + 1e-9, "{lo} {hi}");
        assert!(lo < 1.6 && hi > 3.4, "{lo} {hi}");
        assert!(speeds.iter().all(|v| v.is_finite() && *v > 0.0));
    }

    #[test]
    fn a_simulation_is_named_by_what_it_is() {
        let plain = SimConfig {
            length_m: 30.0,
            ..SimConfig::default()
        };
        assert_eq!(
            survey_name(&plain),
            "Simulated two-level mine (30 m, pinhole lens, seed 1)"
        );
        let harsh = SimConfig {
            slip: true,
            lens: SimLens::Fisheye,
            marker_spacing_m: Some(3.75),
            anchors: false,
            seed: 7,
            ..plain.clone()
        };
        assert_eq!(
            survey_name(&harsh),
            "Simulated two-level mine (30 m, fisheye lens, slipping odometry, \
             a marker every 3.75 m, no anchors, seed 7)"
        );
        let ideal = SimConfig {
            ceiling_relief_m: 0.0,
            anchor_sigma_m: 0.0,
            ..plain.clone()
        };
        assert_eq!(
            survey_name(&ideal),
            "Simulated two-level mine (30 m, pinhole lens, flat ceiling, exact anchors, seed 1)"
        );
    }
}
