//! Registering a run that has no anchors of its own to the map of the runs before it
//! (spec §4.7): its reference frames are refined against that map, in time order, and
//! the confident results become automatic anchors. The first frames start from their
//! coarse estimates (the survey's `coarse_*` columns, or an initial pose an operator
//! set); once some have registered, the run's own odometry carries the alignment to
//! the next frames, with a window that grows with the distance driven since. Each
//! confident fit is aligned again on the map's mosaic by the registration's direct
//! engine ([`crate::register::register_near`]), which places the anchor it makes.

use crate::geometry::{Pose2, wrap_angle};
use crate::mosaic::LevelMosaic;
use crate::params::{Params, RefineParams};
use crate::preprocess::{ProjectionTable, footprint_rect};
use crate::refine::RefineLevel;
use crate::survey::{Anchor, AnchorPose, CoarseSigma, Role, Survey};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Frames refined together (in parallel) from one prediction of the alignment.
const CHUNK: usize = 12;

/// Confident registrations a run needs before it counts as registered: three frames
/// whose places agree with the run's odometry are not a coincidence of a self-similar
/// ceiling.
pub const MIN_AUTOMATIC: usize = 3;

/// How well an automatic anchor is known: the refinement's own precision on a map
/// itself good to a few millimetres (position m, heading rad). The heading is held
/// loosely: many anchors' positions and the run's frame-to-frame registrations fix it
/// better than one fit does.
pub const AUTOMATIC_SIGMA: [f64; 2] = [0.004, 0.01];

/// A registration becomes an anchor only where this much of the frame's footprint
/// lies on the map: fits at the map's edge are weaker than the confidence says.
const MIN_ANCHOR_OVERLAP: f64 = 0.8;

/// An automatic anchor further than this from the solved pose disagrees with the run's
/// odometry and its other anchors, and is left out.
const INCONSISTENT_M: f64 = 0.015;

/// The same for its heading, radians (0.3°): over a stretch of tens of centimetres
/// odometry holds the heading to hundredths of a degree, and an anchor turned by more
/// is a fit biased by ceiling that is not what the map shows (an advanced face).
const INCONSISTENT_RAD: f64 = 0.005;

/// How far the registration's direct alignment may move a confident fit against the
/// map: further, and the two disagree about which minimum it is, and the search's fit
/// stands (position m, heading rad).
const ALIGNED_WITHIN: [f64; 2] = [0.01, 0.005];

/// An automatic anchor aligned directly on the map is known to this many times its
/// fit's own sigmas (they hold for the map's pixels, not for the map's place, which its
/// own registrations fix to about a millimetre), and to no better than
/// [`ALIGNED_SIGMA_FLOOR`] (position m, heading rad).
const ALIGNED_SIGMA_SCALE: f64 = 3.0;
const ALIGNED_SIGMA_FLOOR: [f64; 2] = [0.001, 0.001];

/// Recent anchors the alignment that predicts the next frames is fitted to.
const TRACK_LEN: usize = 6;

/// Where an operator placed one frame of the run (the studio's initial pose).
#[derive(Clone, Debug, PartialEq)]
pub struct InitialPose {
    pub frame_id: String,
    pub world_from_vehicle: Pose2,
}

/// How far a frame may be from where an operator's initial pose puts it, `driven_m`
/// metres of odometry from the placed frame: a hand placement is good to a few
/// decimetres and degrees, and the odometry carried from it loses a few percent.
pub fn initial_pose_sigma(driven_m: f64) -> CoarseSigma {
    CoarseSigma {
        axial_m: 0.3 + 0.02 * driven_m,
        traverse_m: 0.15 + 0.01 * driven_m,
        theta_rad: 3f64.to_radians(),
    }
}

/// The frame an operator places to start a run's registration: its first reference
/// frame in time that has odometry (the registration carries the placement along the
/// odometry from there).
pub fn start_frame(survey: &Survey) -> Option<&crate::survey::Frame> {
    survey
        .usable_frames(Role::Reference)
        .filter(|(_, f)| f.odom.is_some() && !survey.is_excluded(&f.frame_id))
        .map(|(_, f)| f)
        .min_by(|a, b| a.time_s.total_cmp(&b.time_s))
}

/// One registration of a run's reference frame against the map.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FrameRegistration {
    pub frame_id: String,
    /// Where the search started from: `coarse`, `initial_pose` or `odometry`.
    pub seed: &'static str,
    #[serde(with = "crate::geometry::pose_array")]
    pub predicted: Pose2,
    #[serde(with = "crate::geometry::pose_array")]
    pub refined: Pose2,
    pub confidence: f64,
    /// Whether the registration's direct alignment on the map's mosaic placed it (from
    /// the refinement's fit): then `refined` is that alignment's pose.
    pub aligned: bool,
    /// How well the anchor it makes is known (position m, heading rad).
    pub sigma: [f64; 2],
    /// Whether it became an automatic anchor (confident, and not inconsistent).
    pub anchor: bool,
    /// Why not, where it did not.
    pub reason: Option<String>,
    #[serde(with = "crate::geometry::pose_array::option")]
    pub gt: Option<Pose2>,
}

/// What registering a run did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RunRegistration {
    pub frames: Vec<FrameRegistration>,
    /// Frames refined against the map.
    pub tried: usize,
    /// Of those, confident.
    pub confident: usize,
    /// Confident ones left out as inconsistent with the rest.
    pub inconsistent: usize,
    pub frames_per_s: f64,
    pub seconds: f64,
}

impl RunRegistration {
    /// The automatic anchors: every registration kept.
    pub fn anchors(&self, rejected: &std::collections::BTreeSet<String>) -> Vec<Anchor> {
        self.frames
            .iter()
            .filter(|r| r.anchor && !rejected.contains(&r.frame_id))
            .map(|r| Anchor {
                frame_id: r.frame_id.clone(),
                pose: AnchorPose {
                    x: r.refined.x,
                    y: r.refined.y,
                    theta: Some(r.refined.theta),
                },
                sigma: Some(r.sigma),
            })
            .collect()
    }

    /// The most confident registration, for a message on a run that did not register.
    pub fn best(&self) -> Option<&FrameRegistration> {
        self.frames
            .iter()
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
    }
}

/// The rigid `world_from_odom` that best maps recent anchors' odometry poses onto their
/// registered poses.
fn fit_alignment(track: &[(Pose2, Pose2)]) -> Option<Pose2> {
    let recent = &track[track.len().saturating_sub(TRACK_LEN)..];
    if recent.is_empty() {
        return None;
    }
    let (mut s, mut c) = (0.0, 0.0);
    for (odom, world) in recent {
        let d = wrap_angle(world.theta - odom.theta);
        s += d.sin();
        c += d.cos();
    }
    let theta = s.atan2(c);
    let rotation = Pose2::new(0.0, 0.0, theta);
    let (mut x, mut y) = (0.0, 0.0);
    for (odom, world) in recent {
        let [rx, ry] = rotation.rotate([odom.x, odom.y]);
        x += world.x - rx;
        y += world.y - ry;
    }
    let n = recent.len() as f64;
    Some(Pose2::new(x / n, y / n, theta))
}

/// The search window around a pose carried by odometry `driven_m` metres from the
/// nearest anchor: a few centimetres, growing by what a wheel's scale error and a
/// gyro's drift make of that distance; never wider than the refinement's own.
fn carried_window(base: &RefineParams, driven_m: f64) -> RefineParams {
    let mut p = base.clone();
    // At least twice the exclusion radius: the confidence compares the best fit with
    // the best one outside that radius, which must lie in the window.
    let least = 2.5 * base.exclusion_m;
    p.axial_m = (0.1 + 0.04 * driven_m).max(least).min(base.axial_m);
    p.traverse_m = (0.08 + 0.025 * driven_m).max(least).min(base.traverse_m);
    p.rot_rad = (1f64.to_radians() + 0.15f64.to_radians() * driven_m).min(base.rot_rad);
    p
}

struct Planned<'a> {
    frame: &'a crate::survey::Frame,
    seed: &'static str,
    predicted: Pose2,
    window: RefineParams,
}

/// Registers the reference frames of `survey` against `prior` (the map of the runs
/// placed before it, one mosaic per level). Frames beyond the map or over ceiling it
/// does not know simply do not register; the result lists every frame tried.
pub fn register_run(
    survey: &Survey,
    prior: &mut [LevelMosaic],
    initial: Option<&InitialPose>,
    params: &Params,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> RunRegistration {
    let start = std::time::Instant::now();
    let resolution_m = params.mosaic.resolution_m;
    let tables: Vec<ProjectionTable> = survey
        .manifest
        .cameras
        .iter()
        .map(|c| ProjectionTable::new(c, resolution_m * 4.0))
        .collect();
    let mut order: Vec<usize> = survey
        .usable_frames(Role::Reference)
        .filter(|(_, f)| !survey.is_excluded(&f.frame_id))
        .filter(|(_, f)| {
            prior
                .iter()
                .any(|m| m.level == f.level && m.frames_added > 0)
        })
        .map(|(i, _)| i)
        .collect();
    order.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
    let total = order.len();
    let mut out = RunRegistration::default();
    // (odometry, registered world pose) of every confident registration so far.
    let mut track: Vec<(Pose2, Pose2)> = Vec::new();
    // The initial pose as an alignment of the odometry, where it names a frame that has
    // odometry.
    let initial_alignment = initial.and_then(|init| {
        let f = survey.frames.iter().find(|f| f.frame_id == init.frame_id)?;
        Some((init.world_from_vehicle * f.odom?.inverse(), f.odom?))
    });
    for chunk in order.chunks(CHUNK) {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let alignment = fit_alignment(&track);
        let mut planned = Vec::new();
        for &i in chunk {
            let f = &survey.frames[i];
            let from_track = match (alignment, f.odom, track.last()) {
                (Some(world_from_odom), Some(odom), Some(_)) => {
                    let driven = track
                        .iter()
                        .map(|(o, _)| o.distance(&odom))
                        .fold(f64::INFINITY, f64::min);
                    let window = carried_window(&params.refine, driven);
                    // Beyond what the window can hold, a coarse estimate does better.
                    (driven < 12.0).then(|| ("odometry", world_from_odom * odom, window))
                }
                _ => None,
            };
            let from_initial = || {
                let (world_from_odom, odom0) = initial_alignment?;
                let odom = f.odom?;
                Some((
                    "initial_pose",
                    world_from_odom * odom,
                    crate::refine::sigma_window(
                        &params.refine,
                        &initial_pose_sigma(odom0.distance(&odom)),
                    ),
                ))
            };
            let from_coarse = || {
                let coarse = f.coarse?;
                let window = match &f.coarse_sigma {
                    Some(sigma) => crate::refine::sigma_window(&params.refine, sigma),
                    None => params.refine.clone(),
                };
                Some(("coarse", coarse, window))
            };
            let Some((seed, predicted, window)) =
                from_track.or_else(from_initial).or_else(from_coarse)
            else {
                out.frames.push(FrameRegistration {
                    frame_id: f.frame_id.clone(),
                    seed: "none",
                    predicted: Pose2::IDENTITY,
                    refined: Pose2::IDENTITY,
                    confidence: 0.0,
                    aligned: false,
                    sigma: AUTOMATIC_SIGMA,
                    anchor: false,
                    reason: Some(
                        "no coarse estimate, no initial pose, and no registered frame before it"
                            .into(),
                    ),
                    gt: f.gt,
                });
                continue;
            };
            planned.push(Planned {
                frame: f,
                seed,
                predicted,
                window,
            });
        }
        let results = refine_chunk(survey, prior, &tables, &planned, params);
        for (plan, result) in planned.iter().zip(results) {
            out.tried += 1;
            let (refined, confidence, applied, reason) = match &result {
                Ok((r, _)) if r.applied && r.overlap < MIN_ANCHOR_OVERLAP => (
                    r.refined,
                    r.confidence,
                    false,
                    Some(format!(
                        "at the map's edge: {:.0} % of the frame on the map, {:.0} % needed",
                        100.0 * r.overlap,
                        100.0 * MIN_ANCHOR_OVERLAP
                    )),
                ),
                Ok((r, _)) => (r.refined, r.confidence, r.applied, r.reason.clone()),
                Err(e) => (plan.predicted, 0.0, false, Some(e.clone())),
            };
            let aligned = match &result {
                Ok((_, Some(a))) if applied => Some(*a),
                _ => None,
            };
            let (refined, sigma) = match aligned {
                Some((pose, sigma)) => (pose, sigma),
                None => (refined, AUTOMATIC_SIGMA),
            };
            if applied {
                out.confident += 1;
                if let Some(odom) = plan.frame.odom {
                    track.push((odom, refined));
                }
            }
            out.frames.push(FrameRegistration {
                frame_id: plan.frame.frame_id.clone(),
                seed: plan.seed,
                predicted: plan.predicted,
                refined,
                confidence,
                aligned: aligned.is_some(),
                sigma,
                anchor: applied,
                reason,
                gt: plan.frame.gt,
            });
        }
        progress(out.frames.len(), total);
    }
    out.seconds = start.elapsed().as_secs_f64();
    out.frames_per_s = out.tried as f64 / out.seconds.max(1e-9);
    out
}

/// A confident fit aligned again on the map: the pose, and its sigmas (position m,
/// heading rad).
type Aligned = (Pose2, [f64; 2]);

/// Refines a chunk of planned frames in parallel against the part of the map their
/// windows can reach; each confident fit is aligned again on the map's mosaic by the
/// registration's direct engine ([`align_on_map`]), where that agrees with it.
fn refine_chunk(
    survey: &Survey,
    prior: &mut [LevelMosaic],
    tables: &[ProjectionTable],
    planned: &[Planned],
    params: &Params,
) -> Vec<Result<(crate::refine::Refinement, Option<Aligned>), String>> {
    let resolution_m = params.mosaic.resolution_m;
    // Each level's rectangle: every planned footprint, grown by its window.
    let mut levels: Vec<(Option<String>, crate::grid::PixelRect)> = Vec::new();
    for p in planned {
        let camera = survey.camera(p.frame);
        let Some(table) = tables.get(p.frame.camera) else {
            continue;
        };
        let reach = p.window.axial_m.max(p.window.traverse_m) + 0.2;
        let grow = (reach / resolution_m).ceil() as i64;
        let r = footprint_rect(
            table,
            &(p.predicted * camera.vehicle_from_camera),
            resolution_m,
        );
        let r = crate::grid::PixelRect {
            c0: r.c0 - grow,
            q0: r.q0 - grow,
            width: r.width.saturating_add(2 * grow as u32),
            height: r.height.saturating_add(2 * grow as u32),
        };
        match levels.iter_mut().find(|(l, _)| *l == p.frame.level) {
            Some((_, u)) => *u = u.union(&r),
            None => levels.push((p.frame.level.clone(), r)),
        }
    }
    let mut maps: Vec<(Option<String>, Result<RefineLevel, String>)> = Vec::new();
    for (level, rect) in levels {
        let map = match prior.iter_mut().find(|m| m.level == level) {
            Some(mosaic) => {
                let rect = rect.intersect(&mosaic.bounds);
                if rect.is_empty() {
                    Err("outside the map".to_string())
                } else {
                    let relief = mosaic.relief.clone();
                    mosaic
                        .read_rect(rect)
                        .map(|(m, v, w)| {
                            let mut refine_level = RefineLevel::new(
                                level.clone(),
                                rect.c0,
                                rect.q0,
                                crate::map::LevelLayers {
                                    width: rect.width,
                                    height: rect.height,
                                    m,
                                    v: v.iter().map(|&x| (x != 0) as u8).collect(),
                                    w,
                                },
                            );
                            // The map's back, where it has one: fits are placed again
                            // on it, and aligned against it.
                            refine_level.relief = relief;
                            refine_level
                        })
                        .map_err(|e| format!("reading the map: {e}"))
                }
            }
            None => Err("the map has no mosaic of the frame's level".to_string()),
        };
        maps.push((level, map));
    }
    planned
        .par_iter()
        .map(|p| {
            let level = maps
                .iter()
                .find(|(l, _)| *l == p.frame.level)
                .ok_or_else(|| "the map has no mosaic of the frame's level".to_string())?
                .1
                .as_ref()
                .map_err(|e| e.clone())?;
            let image = crate::imageio::load_gray(&survey.image_path(p.frame))?;
            let camera = survey.camera(p.frame);
            let refinement = crate::refine::refine(
                level,
                resolution_m,
                &image,
                camera,
                p.predicted,
                &p.window,
                &params.mosaic,
                crate::refine::SearchOptions::default(),
            );
            let aligned = match (refinement.applied, tables.get(p.frame.camera)) {
                (true, Some(table)) => align_on_map(
                    level,
                    &image,
                    camera,
                    table,
                    refinement.refined,
                    &survey.masks,
                    p.frame.level.as_deref(),
                    params,
                )
                .ok(),
                _ => None,
            };
            Ok((refinement, aligned))
        })
        .collect()
}

/// Aligns a later run's frame (`image`, seen by `camera`), found by the refinement at
/// `found` on the map `level`, again by the registration's direct engine: the frame
/// prepared as a reference frame (on the map's back where it has one), its pixels in
/// the survey's `no_match` masks of level `level_name` left out, Gauss–Newton against
/// the map's mosaic around it, the rival check inside the registration's window. The
/// error says why it was not.
#[allow(clippy::too_many_arguments)]
fn align_on_map(
    level: &RefineLevel,
    image: &crate::imageio::GrayImage,
    camera: &crate::camera::Camera,
    table: &ProjectionTable,
    found: Pose2,
    masks: &[crate::survey::Mask],
    level_name: Option<&str>,
    params: &Params,
) -> Result<Aligned, String> {
    use crate::register::{FrameMap, register_near};
    let r = params.mosaic.resolution_m;
    let map = FrameMap::of_map(level, found * camera.vehicle_from_camera, r);
    // On a map with its relief the frame is projected onto that back where the fit
    // put it, in the map's world (the seed is then the identity, and the alignment a
    // correction of the fit); else on the plane in its vehicle's frame.
    let pose = match level.relief.as_deref() {
        Some(relief) => {
            let no_match: Vec<crate::survey::Mask> = crate::survey::curation::masks_on(
                masks,
                crate::survey::MaskKind::NoMatch,
                level_name,
            )
            .cloned()
            .collect();
            let frame = FrameMap::on_back(
                image,
                camera,
                table,
                &found,
                relief,
                &params.mosaic,
                &no_match,
            );
            let registered = register_near(&map, &frame, camera, Pose2::IDENTITY, params)?;
            (registered.from_from_to * found, registered.fit_sigma)
        }
        None => {
            let no_match = crate::register::no_match_in_vehicle(masks, level_name, &found, camera);
            let frame = FrameMap::new(image, camera, table, &params.mosaic, &no_match);
            let registered = register_near(&map, &frame, camera, found, params)?;
            (registered.from_from_to, registered.fit_sigma)
        }
    };
    let (pose, [along, across, heading]) = pose;
    let turned = wrap_angle(pose.theta - found.theta).abs();
    if pose.distance(&found) > ALIGNED_WITHIN[0] || turned > ALIGNED_WITHIN[1] {
        return Err(format!(
            "the alignment moved the fit {:.1} mm and {:.2}°",
            pose.distance(&found) * 1e3,
            turned.to_degrees()
        ));
    }
    let sigma = [
        (ALIGNED_SIGMA_SCALE * along.max(across)).max(ALIGNED_SIGMA_FLOOR[0]),
        (ALIGNED_SIGMA_SCALE * heading).max(ALIGNED_SIGMA_FLOOR[1]),
    ];
    Ok((pose, sigma))
}

/// Leaves out automatic anchors that disagree with the solve of the run's odometry and
/// other anchors: the worst beyond [`INCONSISTENT_M`] or [`INCONSISTENT_RAD`] first,
/// then solving again, until all agree. Returns how many were left out.
pub fn drop_inconsistent(
    registration: &mut RunRegistration,
    solve: &dyn Fn(&[Anchor]) -> Vec<Option<Pose2>>,
    survey: &Survey,
    rejected: &std::collections::BTreeSet<String>,
) -> usize {
    let mut dropped = 0;
    for _ in 0..registration.frames.len() {
        let anchors = registration.anchors(rejected);
        if anchors.len() < MIN_AUTOMATIC {
            break;
        }
        let poses = solve(&anchors);
        // The worst, by how far beyond its limits it is.
        let mut worst: Option<(usize, f64, f64, f64)> = None;
        for (k, r) in registration.frames.iter().enumerate() {
            if !r.anchor || rejected.contains(&r.frame_id) {
                continue;
            }
            let Some(i) = survey.frames.iter().position(|f| f.frame_id == r.frame_id) else {
                continue;
            };
            let Some(Some(solved)) = poses.get(i) else {
                continue;
            };
            let d = solved.distance(&r.refined);
            let h = wrap_angle(solved.theta - r.refined.theta).abs();
            let excess = (d / INCONSISTENT_M).max(h / INCONSISTENT_RAD);
            if excess > 1.0 && worst.is_none_or(|(_, e, _, _)| excess > e) {
                worst = Some((k, excess, d, h));
            }
        }
        let Some((k, _, d, h)) = worst else { break };
        let r = &mut registration.frames[k];
        r.anchor = false;
        r.reason = Some(format!(
            "inconsistent: {:.0} mm and {:.2}° from where the run's odometry and other anchors put it",
            d * 1e3,
            h.to_degrees()
        ));
        dropped += 1;
    }
    registration.inconsistent += dropped;
    dropped
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_alignment_maps_odometry_onto_the_registered_poses() {
        let world_from_odom = Pose2::new(10.0, -3.0, 0.4);
        let track: Vec<(Pose2, Pose2)> = (0..5)
            .map(|k| {
                let odom = Pose2::new(k as f64 * 0.5, 0.02 * k as f64, 0.01 * k as f64);
                (odom, world_from_odom * odom)
            })
            .collect();
        let fitted = fit_alignment(&track).expect("fitted");
        assert!(fitted.distance(&world_from_odom) < 1e-9, "{fitted:?}");
        assert!((fitted.theta - 0.4).abs() < 1e-9);
        assert!(fit_alignment(&[]).is_none());
    }

    #[test]
    fn the_carried_window_grows_with_distance_and_stays_within_the_refinements() {
        let base = RefineParams::default();
        let near = carried_window(&base, 0.5);
        let far = carried_window(&base, 10.0);
        let beyond = carried_window(&base, 500.0);
        assert!(near.axial_m < far.axial_m && far.axial_m <= base.axial_m);
        assert!(
            near.axial_m >= 2.0 * base.exclusion_m,
            "the confidence needs room"
        );
        assert!(near.traverse_m < far.traverse_m);
        assert_eq!(beyond.axial_m, base.axial_m);
        assert_eq!(beyond.rot_rad, base.rot_rad);
    }
}
