//! A later run over the same mine (`SimConfig::day` 2 and after): the upper drift
//! driven again on another path, under other lighting and with its own odometry, after
//! the drift has advanced [`EXTENSION_M`] beyond the first run's end and a patch of
//! the back has been re-sprayed ([`changed_patch`]). It has no anchors and no marks: its
//! reference frames carry coarse estimates (as a fleet system or Wi-Fi would log them),
//! its query frames coarse estimates and ground truth.

use super::ceiling::Ceiling;
use super::mine::{self, Leg, Mine, Wander};
use super::render::Exposure;
use super::{
    Capture, RenderJob, SimConfig, SimError, SimTruth, Speed, drive, level_ceiling, level_scene,
    push_frames, query_exposure, query_speed, render_frames, shots,
};
use crate::geometry::Pose2;
use crate::rng::Rng;
use crate::survey::{Frame, Manifest, Role, SurveyData};
use std::path::Path;

/// How far the upper drift has advanced by a later run, metres beyond the first run's
/// end of the drift.
pub const EXTENSION_M: f64 = 6.0;

/// The day a later run is simulated on counts from the first run, a week apart.
const DAYS_APART_S: f64 = 7.0 * 86_400.0;

/// The patch of the upper level's back that looks different on a later run, as
/// `[x_min, y_min, x_max, y_max]`: 1.2 m by 1.25 m (1.5 m²) at 70 % of the drift, under
/// the later run's path.
pub fn changed_patch(length_m: f64) -> [f64; 4] {
    let (cx, cy) = (0.7 * length_m, -0.15);
    [cx - 0.6, cy - 0.625, cx + 0.6, cy + 0.625]
}

/// The mine as a later run finds it: the upper drift longer by [`EXTENSION_M`].
pub fn later_mine(length_m: f64) -> Mine {
    let mut m = Mine::new(length_m);
    for g in m.galleries.iter_mut().filter(|g| g.name == "drift_1") {
        g.b[0] += EXTENSION_M;
    }
    m
}

/// The later run's lighting: another lamp, exposure and noise than either run of the
/// first day.
fn later_exposure() -> Exposure {
    Exposure {
        lamp_in_vehicle: [0.2, 0.45],
        lamp_drop_m: 0.4,
        gain: 1.4,
        central_rows_dark: 0.25,
        read_noise_dn: 2.2,
        shot_noise: 0.15,
        flicker: 0.04,
    }
}

/// Simulates the later run into the (empty) folder `out`.
pub(super) fn simulate_later(
    config: &SimConfig,
    photo: Option<super::ceiling::PhotoTexture>,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SurveyData, SimError> {
    let l = config.length_m;
    let day = config.day as u64;
    let mine = later_mine(l);
    let mut rng = Rng::derive(config.seed, 100 + day);
    let patch = changed_patch(l);
    let truth = SimTruth {
        config: config.clone(),
        rssi_d0_dbm: -38.0,
        eta: 2.3,
        sigma_db: 4.0,
        odometry_scale_error: rng.range(0.01, 0.02) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
        gyro_bias_rad_per_m: rng.range(-1.0, 1.0) * 0.02f64.to_radians(),
        changed_patch: Some(patch),
        changed_level: Some(mine::LEVEL_UPPER.to_string()),
        extension_x: Some([l, l + EXTENSION_M]),
    };
    let cams = super::cameras(config);
    let odo = (truth.odometry_scale_error, truth.gyro_bias_rad_per_m);
    let up = Some(mine::LEVEL_UPPER);
    let end = l + EXTENSION_M - 1.5;
    let reference_legs = vec![Leg {
        points: mine::line([0.35 * l, 0.0], [end, 0.0]),
        capture: true,
        gallery: "drift_1",
        level: up,
        floor_z: (0.0, 0.0),
    }];
    let query_legs = vec![Leg {
        points: mine::line([end - 0.5, 0.0], [0.3 * l, 0.0]),
        capture: true,
        gallery: "drift_1",
        level: up,
        floor_z: (0.0, 0.0),
    }];
    let reference_wander = Wander {
        offset_m: -0.2,
        amplitude_m: 0.15,
        wavelength_m: 13.0,
        phase: rng.range(0.0, std::f64::consts::TAU),
        yaw_jitter_rad: 0.8f64.to_radians(),
        yaw_seed: rng.next_u64() as u32,
    };
    let query_wander = Wander {
        offset_m: 0.1,
        amplitude_m: 0.2,
        wavelength_m: 9.0,
        phase: rng.range(0.0, std::f64::consts::TAU),
        yaw_jitter_rad: 1.2f64.to_radians(),
        yaw_seed: rng.next_u64() as u32,
    };
    let t0 = (day - 1) as f64 * DAYS_APART_S;
    let mut odo_rng = Rng::derive(config.seed, 110 + day);
    let reference = drive(
        &reference_legs,
        &reference_wander,
        &Speed::steady(1.2),
        t0,
        odo,
        None,
        &mut odo_rng,
    );
    let query = drive(
        &query_legs,
        &query_wander,
        &query_speed(config, 130 + day),
        t0 + 3_600.0,
        odo,
        None,
        &mut odo_rng,
    );
    let mut shot_rng = Rng::derive(config.seed, 120 + day);
    let reference_shots = shots(
        &reference,
        &reference_legs,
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
    let mut frames: Vec<Frame> = Vec::new();
    let mut jobs: Vec<RenderJob> = Vec::new();
    let mut coarse_rng = Rng::derive(config.seed, 130 + day);
    let id_prefix = format!("d{day}");
    for (run, legs, list) in [
        (&reference, &reference_legs, &reference_shots),
        (&query, &query_legs, &query_shots),
    ] {
        push_frames(
            &mut frames,
            &mut jobs,
            &Capture {
                run,
                legs,
                shots: list,
                coarse_sigma: Some(config.coarse_sigma),
                first_index: 0,
                id_prefix: &id_prefix,
            },
            &cams,
            config,
            &mut coarse_rng,
        );
    }
    let wifi = super::wifi::simulate(
        &mine,
        &[(&reference, &reference_legs), (&query, &query_legs)],
        &truth,
        &mut Rng::derive(config.seed, 140 + day),
    );
    let data = SurveyData {
        manifest: Manifest {
            name: super::survey_name(config),
            cameras: cams.clone(),
        },
        frames,
        access_points: wifi.access_points,
        galleries: wifi.galleries,
        scans: wifi.scans,
        graph: Some(wifi.graph),
        ..Default::default()
    };
    super::write_tables(out, &data, &truth)?;
    if !config.render_images {
        return Ok(data);
    }
    let ceiling: Ceiling =
        level_ceiling(config, mine::LEVEL_UPPER, photo).with_changed_patch(patch);
    let scenes = [(
        mine::LEVEL_UPPER,
        level_scene(&mine, mine::LEVEL_UPPER, &ceiling),
    )];
    let exposures = [later_exposure(), query_exposure()];
    render_frames(
        config, &cams, &data, &jobs, &scenes, &exposures, out, progress,
    )?;
    Ok(data)
}

/// A later run's true reference path starts in the first run's map: its first frame is
/// this far along the drift (for tests that check where registration can begin).
pub fn later_start(length_m: f64) -> Pose2 {
    Pose2::new(0.35 * length_m, 0.0, 0.0)
}
