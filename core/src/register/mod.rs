//! Registration of reference frames against each other on the ceiling plane (spec
//! §4.2, v2). Pairs of frames whose footprints overlap (the next frames of the same
//! camera, and frames of other passes over the same ceiling) are registered directly:
//! one frame, preprocessed as for the mosaic, is the map, and the other is refined
//! against it with the refinement's search, seeded by the guessed relative pose; where
//! switched on, the camera's flat field is divided out of both first (`flat_field`),
//! and the heading refined by the two frames' affine misfit ([`affine`]). Each
//! confident registration is a relative-pose edge with standard deviations taken from
//! the sharpness of the score's minimum; a featureless or ambiguous pair gives no edge.

use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::imageio::GrayImage;
use crate::params::{MosaicParams, Params, RefineParams};
use crate::preprocess::{ProjectionTable, prepare_frame};
use crate::refine::{RefineLevel, SearchOptions, refine};
use crate::survey::Survey;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

pub mod affine;
mod flat_field;
mod memo;
mod pairs;
pub mod relief;

pub use memo::RegistrationMemo;
pub use pairs::candidate_pairs;

/// Two reference frames to register, by index into the survey's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pair {
    pub from: usize,
    pub to: usize,
    /// Frames of different passes (not the next frames of one camera).
    pub loop_closure: bool,
}

/// A registration: the relative pose of two frames' vehicles, and how well the images
/// determine it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Registration {
    pub pair: Pair,
    /// `from_from_to`: the vehicle of `to` in the frame of the vehicle of `from`.
    pub from_from_to: Pose2,
    /// Standard deviation of the position along the motion (the largest), and across
    /// it, metres, and of the heading, radians.
    pub sigma_m: f64,
    pub sigma_across_m: f64,
    pub sigma_rad: f64,
    pub confidence: f64,
    pub score: f64,
    /// How much farther the ceiling is over `to`'s footprint than over `from`'s, read
    /// from the affine misfit's stretch along the motion (with `register.relief`).
    pub depth_step: Option<DepthStep>,
}

/// The change of the ceiling's depth between two registered frames' footprints: where
/// the back is not the plane the mosaic assumes, the apparent motion on the plane is
/// the camera's scaled by `h / Z`, and the misfit's stretch along it is `-(Z_to -
/// Z_from) / h`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthStep {
    /// `Z_to - Z_from`, metres.
    pub metres: f64,
    pub sigma_m: f64,
}

/// What [`register`] measured of one pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Registered {
    pub from_from_to: Pose2,
    pub sigma_m: f64,
    pub sigma_across_m: f64,
    pub sigma_rad: f64,
    pub confidence: f64,
    pub score: f64,
    pub depth_step: Option<DepthStep>,
}

/// A pair that gave no edge, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Unregistered {
    pub pair: Pair,
    pub reason: String,
}

/// Every pair's outcome.
#[derive(Clone, Debug, Default)]
pub struct RegistrationReport {
    pub edges: Vec<Registration>,
    pub failed: Vec<Unregistered>,
    pub seconds: f64,
}

/// The sharpness a registration's standard deviation is read from: one sigma is the
/// shift at which the score's parabola rises by this fraction of its minimum. Chosen so
/// that the sigmas match the errors measured on simulated photographs (the `register`
/// tests check it).
pub const SIGMA_RISE: f64 = 0.02;
/// No registration is trusted below these standard deviations.
pub const SIGMA_FLOOR_M: f64 = 0.000_2;
pub const SIGMA_FLOOR_RAD: f64 = 0.003;
/// No heading the affine misfit turns is trusted below this: on the photograph surveys
/// the turned headings' errors have about 0.06 mrad standard deviation with a relief of
/// centimetres and 0.03 mrad without, where the misfit's own sigma says 0.02.
pub const TURN_SIGMA_FLOOR_RAD: f64 = 0.000_1;
/// And not below this fraction of the distance between the two frames: where the
/// ceiling is not a plane (relief of centimetres), the apparent motion on the assumed
/// plane is off by up to a few tenths of a percent.
pub const SIGMA_PER_M: f64 = 0.005;

/// The central part of a frame that is registered (forward, left), metres: more of the
/// frame than a query's, since consecutive frames overlap by most of their footprint.
pub const REGISTER_PATCH_M: [f64; 2] = [4.0, 3.0];

/// The refinement parameters a registration searches with: the registration's window
/// around the guess, the reference frames' gain for the frame being registered.
fn search_params(params: &Params) -> RefineParams {
    RefineParams {
        gamma_q: params.mosaic.gamma_r,
        axial_m: params.register.axial_m,
        traverse_m: params.register.traverse_m,
        rot_rad: params.register.rot_rad,
        rot_step_rad: params.register.rot_step_rad,
        threshold: params.register.min_confidence,
        query_width_m: REGISTER_PATCH_M[0],
        query_height_m: REGISTER_PATCH_M[1],
        ..params.refine.clone()
    }
}

/// One frame as the map another is registered against.
pub struct FrameMap {
    level: RefineLevel,
    world_from_vehicle: Pose2,
    world_from_camera: Pose2,
    /// The map's values around its camera smoothed for the affine misfits
    /// ([`affine::smoothed`]), made on first use (after any masking) and shared by
    /// every frame registered to it.
    smoothed: std::sync::OnceLock<affine::SmoothedGrid>,
}

impl FrameMap {
    /// `image` preprocessed as a reference frame at `world_from_vehicle`.
    pub fn new(
        image: &GrayImage,
        camera: &Camera,
        table: &ProjectionTable,
        world_from_vehicle: Pose2,
        mosaic: &MosaicParams,
    ) -> FrameMap {
        let world_from_camera = world_from_vehicle * camera.vehicle_from_camera;
        let prepared = prepare_frame(
            image,
            table,
            &world_from_camera,
            mosaic.resolution_m,
            mosaic.l_patch,
            mosaic.gamma_r,
            None,
        );
        let v: Vec<u8> = prepared.valid.iter().map(|&x| (x != 0) as u8).collect();
        let w: Vec<u16> = v.iter().map(|&x| x as u16).collect();
        let layers = crate::map::LevelLayers {
            width: prepared.rect.width,
            height: prepared.rect.height,
            m: prepared.value,
            v,
            w,
        };
        FrameMap {
            level: RefineLevel::new(None, prepared.rect.c0, prepared.rect.q0, layers),
            world_from_vehicle,
            world_from_camera,
            smoothed: std::sync::OnceLock::new(),
        }
    }
}

impl FrameMap {
    /// The pixels inside the `no_match` masks of `level` (placed by the guessed pose)
    /// do not count in the registration's score.
    pub fn mask_no_match(&mut self, masks: &[crate::survey::Mask], level: Option<&str>, r: f64) {
        let layers = &mut self.level.layers;
        let (w, h) = (layers.width as usize, layers.height as usize);
        let (c0, q0) = (self.level.c0, self.level.q0);
        let (v, weights) = (&mut layers.v, &mut layers.w);
        crate::survey::curation::for_pixels_inside(
            crate::survey::curation::masks_on(masks, crate::survey::MaskKind::NoMatch, level),
            r,
            (c0, q0),
            (w, h),
            |i| {
                if let (Some(x), Some(y)) = (v.get_mut(i), weights.get_mut(i)) {
                    (*x, *y) = (0, 0);
                }
            },
        );
    }
}

/// Registers the frame `image` (seen by `camera`, guessed at `world_from_vehicle`)
/// against `map`. The error says why the pair gives no edge.
pub fn register(
    map: &FrameMap,
    image: &GrayImage,
    camera: &Camera,
    table: &ProjectionTable,
    world_from_vehicle: Pose2,
    params: &Params,
) -> Result<Registered, String> {
    let search = search_params(params);
    let r = params.mosaic.resolution_m;
    let fit = refine(
        &map.level,
        r,
        image,
        camera,
        world_from_vehicle,
        &search,
        &params.mosaic,
        SearchOptions::default(),
    );
    if !fit.score.is_finite() {
        return Err(fit.reason.unwrap_or_else(|| "no overlap".into()));
    }
    if fit.confidence < params.register.min_confidence {
        return Err(format!(
            "ambiguous: confidence {:.3} below {:.3}",
            fit.confidence, params.register.min_confidence
        ));
    }
    // A best fit on the window's edge is a minimum outside it, not a registration.
    let moved = world_from_vehicle.between(&fit.refined);
    let (c, s) = (
        world_from_vehicle.theta.cos(),
        world_from_vehicle.theta.sin(),
    );
    let (dx, dy) = (
        fit.refined.x - world_from_vehicle.x,
        fit.refined.y - world_from_vehicle.y,
    );
    let (axial, traverse) = (c * dx + s * dy, -s * dx + c * dy);
    let g = &params.register;
    if axial.abs() > g.axial_m - 2.0 * r
        || traverse.abs() > g.traverse_m - 2.0 * r
        || (g.rot_rad > search.rot_step_rad && moved.theta.abs() > g.rot_rad - search.rot_step_rad)
    {
        return Err("the best fit is at the edge of the search window".into());
    }
    let [cx, cy, ck] = fit.curvature;
    if cx <= 0.0 || cy <= 0.0 {
        return Err("featureless: the score has no sharp minimum".into());
    }
    let rise = SIGMA_RISE * fit.score.max(1e-3);
    let sigma_px = ((rise / cx + rise / cy) / 2.0).sqrt();
    let from_from_to_guess = map.world_from_vehicle.between(&world_from_vehicle);
    let span = from_from_to_guess.x.hypot(from_from_to_guess.y);
    // The relief's error is a scaling of the motion: across it, with the affine step,
    // only the fit's own.
    let sigma_m = (sigma_px * r).max(SIGMA_FLOOR_M + SIGMA_PER_M * span);
    let sigma_across_m = if params.register.affine {
        (sigma_px * r).max(SIGMA_FLOOR_M)
    } else {
        sigma_m
    };
    let sigma_rad = if ck > 0.0 {
        ((rise / ck).sqrt() * search.rot_step_rad).max(SIGMA_FLOOR_RAD)
    } else {
        search.rot_rad.max(search.rot_step_rad)
    };
    // The affine misfit refines the heading, and its sigma is the misfit's own (the
    // rigid fit's floor is the relief's bias, which the misfit does not have).
    let correction = affine::correct(map, image, camera, table, &fit.refined, params);
    let (refined, sigma_rad) = match correction.turned {
        Some((turned, sigma)) => (turned, sigma.max(TURN_SIGMA_FLOOR_RAD)),
        None => (fit.refined, sigma_rad),
    };
    Ok(Registered {
        from_from_to: map.world_from_vehicle.between(&refined),
        sigma_m,
        sigma_across_m,
        sigma_rad,
        confidence: fit.confidence,
        score: fit.score,
        depth_step: correction.depth_step,
    })
}

/// Registers every pair, in parallel, `from` frames in time order in chunks (so only a
/// chunk's images are held at once). `progress(done, total)` is called as pairs finish.
pub fn register_pairs(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> RegistrationReport {
    let start = std::time::Instant::now();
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
                .then(|| flat_field::of_camera(survey, pairs, camera))
                .flatten()
        })
        .collect();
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
    let done = AtomicUsize::new(0);
    let mut report = RegistrationReport::default();
    for chunk in by_from.chunks(32) {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let mut needed: Vec<usize> = chunk
            .iter()
            .flat_map(|(a, ps)| std::iter::once(*a).chain(ps.iter().map(|p| p.to)))
            .collect();
        needed.sort_unstable();
        needed.dedup();
        let images: HashMap<usize, Result<Arc<GrayImage>, String>> = needed
            .par_iter()
            .map(|&i| {
                let frame = &survey.frames[i];
                let flat = flats.get(frame.camera).and_then(|f| f.as_ref());
                (
                    i,
                    crate::imageio::load_gray(&survey.image_path(frame)).map(|image| {
                        Arc::new(match flat {
                            Some(f) => f.flattened(&image),
                            None => image,
                        })
                    }),
                )
            })
            .collect();
        let outcomes: Vec<Vec<Result<Registration, Unregistered>>> = chunk
            .par_iter()
            .map(|(a, ps)| {
                let fail = |p: &Pair, reason: String| Err(Unregistered { pair: *p, reason });
                let frame_a = &survey.frames[*a];
                let (Some(Ok(image_a)), Some(pose_a)) =
                    (images.get(a), world_from_vehicle_guess[*a])
                else {
                    return ps
                        .iter()
                        .map(|p| fail(p, "its image cannot be read".into()))
                        .collect();
                };
                let camera_a = &survey.manifest.cameras[frame_a.camera];
                let mut map = FrameMap::new(
                    image_a,
                    camera_a,
                    &tables[frame_a.camera],
                    pose_a,
                    &params.mosaic,
                );
                map.mask_no_match(
                    &survey.masks,
                    frame_a.level.as_deref(),
                    params.mosaic.resolution_m,
                );
                ps.iter()
                    .map(|p| {
                        let frame_b = &survey.frames[p.to];
                        let out = match (images.get(&p.to), world_from_vehicle_guess[p.to]) {
                            (Some(Ok(image_b)), Some(pose_b)) => {
                                let camera_b = &survey.manifest.cameras[frame_b.camera];
                                let table_b = &tables[frame_b.camera];
                                match register(&map, image_b, camera_b, table_b, pose_b, params) {
                                    Ok(r) => Ok(Registration {
                                        pair: *p,
                                        from_from_to: r.from_from_to,
                                        sigma_m: r.sigma_m,
                                        sigma_across_m: r.sigma_across_m,
                                        sigma_rad: r.sigma_rad,
                                        confidence: r.confidence,
                                        score: r.score,
                                        depth_step: r.depth_step,
                                    }),
                                    Err(reason) => fail(p, reason),
                                }
                            }
                            _ => fail(p, "its image cannot be read".into()),
                        };
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, pairs.len());
                        out
                    })
                    .collect()
            })
            .collect();
        for outcome in outcomes.into_iter().flatten() {
            match outcome {
                Ok(e) => report.edges.push(e),
                Err(u) => report.failed.push(u),
            }
        }
    }
    report.seconds = start.elapsed().as_secs_f64();
    report
}

/// What registration did, for the build's report.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RegistrationSummary {
    pub pairs: usize,
    pub edges: usize,
    pub loop_closures: usize,
    /// Pairs that gave no edge, by reason (featureless, ambiguous, window edge, ...).
    pub failed: std::collections::BTreeMap<String, usize>,
    pub seconds: f64,
    /// Wall time per pair on all cores, milliseconds.
    pub ms_per_pair: f64,
}

/// The report's summary of a registration run.
pub fn summarise(pairs: &[Pair], report: &RegistrationReport) -> RegistrationSummary {
    let mut failed = std::collections::BTreeMap::new();
    for f in &report.failed {
        // The reason without its numbers, so like reasons count together.
        let kind = f.reason.split(':').next().unwrap_or(&f.reason).to_string();
        *failed.entry(kind).or_insert(0) += 1;
    }
    RegistrationSummary {
        pairs: pairs.len(),
        edges: report.edges.len(),
        loop_closures: report.edges.iter().filter(|e| e.pair.loop_closure).count(),
        failed,
        seconds: report.seconds,
        ms_per_pair: if pairs.is_empty() {
            0.0
        } else {
            report.seconds * 1e3 / pairs.len() as f64
        },
    }
}

/// Runs of at least three consecutive frames (of one camera) that registered to none of
/// their neighbours: there odometry alone places the map, and the build says so.
pub fn unregistered_stretches(
    survey: &Survey,
    pairs: &[Pair],
    report: &RegistrationReport,
) -> Vec<crate::error::Warning> {
    let mut registered: std::collections::HashSet<usize> = Default::default();
    for e in report.edges.iter().filter(|e| !e.pair.loop_closure) {
        registered.insert(e.pair.from);
        registered.insert(e.pair.to);
    }
    let reason_of: HashMap<usize, &str> = report
        .failed
        .iter()
        .map(|f| (f.pair.from, f.reason.as_str()))
        .collect();
    let mut tried: Vec<usize> = pairs
        .iter()
        .filter(|p| !p.loop_closure)
        .flat_map(|p| [p.from, p.to])
        .collect();
    tried.sort_by(|&a, &b| {
        let (fa, fb) = (&survey.frames[a], &survey.frames[b]);
        (fa.camera, fa.time_s)
            .partial_cmp(&(fb.camera, fb.time_s))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    tried.dedup();
    let mut out = Vec::new();
    let mut run: Vec<usize> = Vec::new();
    let mut flush = |run: &mut Vec<usize>| {
        if run.len() >= 3 {
            let (first, last) = (run[0], run[run.len() - 1]);
            let why = run
                .iter()
                .find_map(|i| reason_of.get(i))
                .copied()
                .unwrap_or("no confident registration");
            out.push(crate::error::Warning {
                location: format!(
                    "frames `{}` to `{}`",
                    survey.frames[first].frame_id, survey.frames[last].frame_id
                ),
                message: format!(
                    "{} frames registered to none of their neighbours ({why}): odometry alone places them",
                    run.len()
                ),
            });
        }
        run.clear();
    };
    let mut camera = None;
    for &i in &tried {
        if camera != Some(survey.frames[i].camera) {
            flush(&mut run);
            camera = Some(survey.frames[i].camera);
        }
        if registered.contains(&i) {
            flush(&mut run);
        } else {
            run.push(i);
        }
    }
    flush(&mut run);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::angle_diff;
    use crate::params::RegisterParams;

    fn map_and_frames(spacing: f64) -> (Camera, Vec<GrayImage>, Params, FrameMap) {
        // The flat field the build divides out first, from frames 2.5 m apart (as the
        // build's come from all over the survey, so that the ceiling averages away).
        let (_, spread) = crate::simulate::render_drift_frames(7, 16, 2.5);
        let field = flat_field::mean_of(&spread).unwrap();
        let (camera, frames) = crate::simulate::render_drift_frames(7, 3, spacing);
        let frames: Vec<GrayImage> = frames.iter().map(|f| field.flattened(f)).collect();
        let params = Params::default();
        let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
        let map = FrameMap::new(
            &frames[0],
            &camera,
            &table,
            Pose2::new(3.0, 0.2, 0.0),
            &params.mosaic,
        );
        (camera, frames, params, map)
    }

    #[test]
    fn a_known_offset_is_recovered_to_a_fraction_of_a_millimetre() {
        let (camera, frames, params, map) = map_and_frames(0.5);
        for (k, guess_error) in [(1, [0.12, -0.05, 0.01]), (2, [-0.2, 0.08, -0.015])] {
            let truth = Pose2::new(3.0 + 0.5 * k as f64, 0.2, 0.0);
            let guess = Pose2::new(
                truth.x + guess_error[0],
                truth.y + guess_error[1],
                guess_error[2],
            );
            let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
            let Registered {
                from_from_to,
                sigma_m,
                sigma_rad,
                confidence,
                ..
            } = register(&map, &frames[k], &camera, &table, guess, &params).unwrap();
            let expected = Pose2::new(0.5 * k as f64, 0.0, 0.0);
            let error_m = from_from_to.distance(&expected);
            let error_rad = angle_diff(from_from_to.theta, 0.0).abs();
            println!(
                "frame {k}: error {:.3} mm, {:.4} deg; sigma {:.3} mm, {:.4} deg; confidence {confidence:.3}",
                error_m * 1e3,
                error_rad.to_degrees(),
                sigma_m * 1e3,
                sigma_rad.to_degrees()
            );
            // Sub-millimetre at 0.5 m; at 1 m the ceiling's 3 cm of relief, which
            // scales the apparent motion, leaves up to 1.5 mm.
            let limit_m = if k == 1 { 0.001 } else { 0.0015 };
            assert!(error_m < limit_m, "{} mm", error_m * 1e3);
            assert!(
                error_rad < 0.1f64.to_radians(),
                "{} deg",
                error_rad.to_degrees()
            );
            // The sigmas are honest: the errors lie within two of them.
            assert!(error_m < 2.0 * sigma_m && error_rad < 2.0 * sigma_rad);
            // Never below the floor, which grows with the pair's (guessed) distance.
            assert!(
                sigma_m > SIGMA_FLOOR_M + SIGMA_PER_M * 0.25 && sigma_m < 0.01,
                "{sigma_m}"
            );
        }
    }

    /// A survey of one camera driving 10 m east and back west over the same ceiling.
    fn out_and_back() -> (Survey, crate::anchors::ReferencePoses) {
        let camera = crate::simulate::render_drift_frames(1, 1, 0.5).0;
        let mut frames = Vec::new();
        let mut poses = Vec::new();
        for k in 0..40 {
            let (x, theta) = if k < 20 {
                (k as f64 * 0.5, 0.0)
            } else {
                ((39 - k) as f64 * 0.5 + 0.1, std::f64::consts::PI)
            };
            let pose = Pose2::new(x, 0.05 * (k % 3) as f64, theta);
            frames.push(crate::survey::Frame::odometry_only(
                format!("r{k}"),
                k as f64,
                pose,
            ));
            poses.push(Some(pose));
        }
        let survey = Survey {
            root: std::path::PathBuf::new(),
            data: crate::survey::SurveyData {
                manifest: crate::survey::Manifest {
                    name: "out and back".into(),
                    cameras: vec![camera],
                },
                frames,
                ..Default::default()
            },
            skipped: Vec::new(),
            warnings: Vec::new(),
        };
        let guess = crate::anchors::solve_reference_poses(&survey.frames, &[], &Default::default());
        assert_eq!(guess.world_from_vehicle, poses);
        (survey, guess)
    }

    #[test]
    fn pairs_are_the_next_frames_and_the_other_pass() {
        let (survey, guess) = out_and_back();
        let pairs = candidate_pairs(
            &survey,
            &guess.world_from_vehicle,
            &RegisterParams::default(),
        );
        let next: Vec<&Pair> = pairs.iter().filter(|p| !p.loop_closure).collect();
        let loops: Vec<&Pair> = pairs.iter().filter(|p| p.loop_closure).collect();
        // Each frame with its next two (the turn at the far end breaks none: the
        // footprints still overlap).
        assert_eq!(next.len(), 39 + 38, "{next:?}");
        assert!(
            next.iter()
                .all(|p| p.to == p.from + 1 || p.to == p.from + 2)
        );
        // Every frame of the first pass meets the second pass over the same ceiling,
        // at most twice, and never a frame of its own stretch of the run.
        assert!(loops.len() >= 30, "{}", loops.len());
        assert!(
            loops
                .iter()
                .all(|p| p.from < 20 && p.to >= 20 && p.to.abs_diff(p.from) > 3)
        );
        for a in 0..20 {
            assert!(loops.iter().filter(|p| p.from == a).count() <= 2);
        }
        // Turned off with neighbours = 0.
        let off = RegisterParams {
            neighbours: 0,
            ..Default::default()
        };
        assert!(candidate_pairs(&survey, &guess.world_from_vehicle, &off).is_empty());
    }

    #[test]
    fn a_featureless_pair_gives_no_edge() {
        let (camera, frames, params, _) = map_and_frames(0.5);
        let flat = GrayImage::from_u8(
            frames[0].width,
            frames[0].height,
            &vec![128u8; (frames[0].width * frames[0].height) as usize],
        );
        let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
        let map = FrameMap::new(
            &flat,
            &camera,
            &table,
            Pose2::new(3.0, 0.2, 0.0),
            &params.mosaic,
        );
        let got = register(
            &map,
            &flat,
            &camera,
            &table,
            Pose2::new(3.5, 0.2, 0.0),
            &params,
        );
        assert!(got.is_err(), "{got:?}");
    }

    #[test]
    fn a_fit_at_the_window_edge_gives_no_edge() {
        let (camera, frames, params, map) = map_and_frames(0.5);
        // The guess is 0.6 m off, twice the window's half-range: the true pose is
        // outside, and the best fit inside sits on its edge or is ambiguous.
        let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
        let got = register(
            &map,
            &frames[1],
            &camera,
            &table,
            Pose2::new(4.1, 0.2, 0.0),
            &params,
        );
        assert!(got.is_err(), "{got:?}");
    }
}
