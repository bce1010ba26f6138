//! Registration of reference frames against each other on the ceiling plane (spec
//! §4.2, v2). Pairs of frames whose footprints overlap (the next frames of the same
//! camera, and frames of other passes over the same ceiling) are registered directly:
//! each frame is prepared once at its guessed pose, and a pair is aligned by
//! [`direct`] from the guess, with the refinement's exhaustive search as the fallback
//! where the guess is far off; where switched on, the camera's flat field is divided
//! out of the frames first (`flat_field`), and the heading refined by the two frames'
//! affine misfit ([`affine`]). Each confident registration is a relative-pose edge with
//! standard deviations from the alignment's Hessian; a featureless or ambiguous pair
//! gives no edge.

use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::imageio::GrayImage;
use crate::params::{MosaicParams, Params, RefineParams};
use crate::preprocess::ProjectionTable;
use crate::refine::{RefineLevel, SearchOptions, refine};
use crate::survey::Survey;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

pub mod affine;
pub mod direct;
mod flat_field;
mod pairs;
pub mod relief;
pub mod store;

pub use pairs::candidate_pairs;
pub use store::RegistrationStore;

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
    /// The guess was far off: the exhaustive search found the fit.
    pub searched: bool,
    /// The fit's own standard deviations along the motion and across it (metres) and
    /// of the heading (radians), from its Hessian and residual, before the floors.
    pub fit_sigma: [f64; 3],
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
    /// Pairs whose outcome was taken from the store, not registered.
    pub remembered: usize,
}

/// No registration's position is trusted below this standard deviation.
pub const SIGMA_FLOOR_M: f64 = 0.000_2;
/// No registration's heading, the rigid fit's or the one the affine misfit turns, is
/// trusted below this: on the photograph surveys
/// the turned headings' errors have about 0.06 mrad standard deviation with a relief of
/// centimetres and 0.03 mrad without, where the misfit's own sigma says 0.02.
pub const TURN_SIGMA_FLOOR_RAD: f64 = 0.000_1;
/// And not below this fraction of the distance between the two frames: where the
/// ceiling is not a plane (relief of centimetres), the apparent motion on the assumed
/// plane is off by up to a few tenths of a percent.
pub const SIGMA_PER_M: f64 = 0.005;

/// The central part of a frame that is registered (forward, left), metres: narrower
/// than a pinhole's footprint, whose far field (the lens' strongest distortion, the
/// coarsest ground per camera pixel) biased the fits (see [`direct`]).
pub const REGISTER_PATCH_M: [f64; 2] = [3.0, 2.2];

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

/// One reference frame ready for registration, in its own vehicle's frame (the
/// vehicle at the origin, heading along x): on the ceiling grid as the direct
/// alignment reads it ([`direct::FrameGrids`]), and, made on first use, as the map the
/// exhaustive search of the fallback reads. Nothing of it depends on where the frame
/// is guessed to be, so a pair's registration depends only on its two frames and the
/// seed between them (spec §4.2, v3), and is remembered by those ([`store`]).
pub struct FrameMap {
    grids: direct::FrameGrids,
    prepared: crate::preprocess::PreparedFrame,
    level: std::sync::OnceLock<RefineLevel>,
    vehicle_from_camera: Pose2,
}

impl FrameMap {
    /// `image` preprocessed as a reference frame in its vehicle's frame; the pixels
    /// inside the `no_match` masks (in the vehicle's frame, [`no_match_in_vehicle`])
    /// are left out.
    pub fn new(
        image: &GrayImage,
        camera: &Camera,
        table: &ProjectionTable,
        mosaic: &MosaicParams,
        no_match: &[crate::survey::Mask],
    ) -> FrameMap {
        let vehicle_from_camera = camera.vehicle_from_camera;
        let r = mosaic.resolution_m;
        let mut prepared = crate::preprocess::prepare_frame_within(
            image,
            table,
            &vehicle_from_camera,
            r,
            mosaic.l_patch,
            mosaic.gamma_r,
            Some(direct::crop_rect(&vehicle_from_camera, r, REGISTER_PATCH_M)),
            None,
        );
        let rect = prepared.rect;
        let valid = &mut prepared.valid;
        crate::survey::curation::for_pixels_inside(
            no_match.iter(),
            r,
            (rect.c0, rect.q0),
            (rect.width as usize, rect.height as usize),
            |i| {
                if let Some(x) = valid.get_mut(i) {
                    *x = 0;
                }
            },
        );
        let grids = direct::FrameGrids::new(&prepared, vehicle_from_camera, r, REGISTER_PATCH_M);
        FrameMap {
            grids,
            prepared,
            level: std::sync::OnceLock::new(),
            vehicle_from_camera,
        }
    }

    /// The frame as a map for the refinement's search.
    fn refine_level(&self) -> &RefineLevel {
        self.level.get_or_init(|| {
            let p = &self.prepared;
            let v: Vec<u8> = p.valid.iter().map(|&x| (x != 0) as u8).collect();
            let w: Vec<u16> = v.iter().map(|&x| x as u16).collect();
            let m: Vec<u8> = p
                .value
                .iter()
                .zip(&v)
                .map(|(&value, &seen)| if seen != 0 { value } else { 0 })
                .collect();
            let layers = crate::map::LevelLayers {
                width: p.rect.width,
                height: p.rect.height,
                m,
                v,
                w,
            };
            RefineLevel::new(None, p.rect.c0, p.rect.q0, layers)
        })
    }

    /// The camera's position in the vehicle's frame, where the template's warp pivots.
    fn pivot(&self) -> [f64; 2] {
        [self.vehicle_from_camera.x, self.vehicle_from_camera.y]
    }
}

/// The `no_match` masks on `level` that reach the registered crop of a frame of
/// `camera` guessed at `world_from_vehicle`, moved into its vehicle's frame: the only
/// way a frame's preparation depends on where it is guessed to be.
pub fn no_match_in_vehicle(
    masks: &[crate::survey::Mask],
    level: Option<&str>,
    world_from_vehicle: &Pose2,
    camera: &Camera,
) -> Vec<crate::survey::Mask> {
    use crate::survey::curation::masks_on;
    let vehicle_from_world = world_from_vehicle.inverse();
    let c = camera.vehicle_from_camera;
    // The crop's circumscribed square about the camera, in the vehicle's frame.
    let reach = direct::crop_half_m(REGISTER_PATCH_M);
    let reach = reach[0].hypot(reach[1]);
    masks_on(masks, crate::survey::MaskKind::NoMatch, level)
        .map(|m| crate::survey::Mask {
            kind: m.kind,
            level: m.level.clone(),
            rings: m
                .rings
                .iter()
                .map(|ring| {
                    ring.iter()
                        .map(|&p| vehicle_from_world.transform(p))
                        .collect()
                })
                .collect(),
        })
        .filter(|m| {
            let [x0, y0, x1, y1] = m.bounds();
            x0 <= c.x + reach && x1 >= c.x - reach && y0 <= c.y + reach && y1 >= c.y - reach
        })
        .collect()
}

/// How a registration was found.
enum Found {
    /// Gauss–Newton from the guess, with the window's best rival's ratio.
    Direct(direct::Aligned, f64),
    /// The exhaustive search's fit, refined by Gauss–Newton.
    Searched(direct::Aligned, f64),
}

/// Registers `frame` (the frame `image`, seen by `camera`) against `map`, with `frame`'s
/// vehicle guessed at `seed` in `map`'s (the relative pose odometry or the guessed
/// poses give): direct alignment from the seed, and where that is not the best
/// explanation inside the search window (the seed far off: slip, a loop), the
/// refinement's exhaustive search, refined by the direct alignment. The error says why
/// the pair gives no edge.
pub fn register(
    map: &FrameMap,
    frame: &FrameMap,
    image: &GrayImage,
    camera: &Camera,
    seed: Pose2,
    params: &Params,
) -> Result<Registered, String> {
    let g = &params.register;
    let pivot = map.pivot();
    // Both frames are prepared in their own vehicle's frame: the image's grid shows at
    // `seed⁻¹ · p` what the map's shows at `p`.
    let centre = direct::Warp::of_world(&seed.inverse(), pivot);
    // The window's shifts on the coarsest level: the best is where Gauss–Newton starts,
    // the others the rivals it must beat.
    let cells = direct::scan(
        &map.grids,
        &frame.grids,
        &centre,
        0.0,
        [g.axial_m, g.traverse_m],
    );
    let start = cells.first().map_or(centre, |c| c.1);
    let direct = direct::align(&map.grids, &frame.grids, start, direct::LEVELS - 1)
        .filter(|a| a.converged)
        .and_then(|a| {
            let rival = direct::rival(&map.grids, &frame.grids, &cells, &a.warp)?;
            (rival.best_cost <= rival.rival_cost).then(|| Found::Direct(a, rival.confidence()))
        });
    let found = match direct {
        Some(found) => found,
        None => search_and_align(map, frame, image, camera, seed, params)?,
    };
    let (aligned, confidence, searched) = match found {
        Found::Direct(a, c) => (a, c, false),
        Found::Searched(a, c) => (a, c, true),
    };
    if confidence < g.min_confidence {
        return Err(format!(
            "ambiguous: confidence {confidence:.3} below {:.3}",
            g.min_confidence
        ));
    }
    // The image's grid shows at `warp(X)` what the map's shows at `X`: its vehicle is
    // where the warp's inverse takes it, in the map vehicle's frame.
    let from_from_to = aligned.warp.in_world(pivot).inverse();
    // A fit outside the window is a minimum outside it, not a registration.
    let (c, s) = (seed.theta.cos(), seed.theta.sin());
    let (dx, dy) = (from_from_to.x - seed.x, from_from_to.y - seed.y);
    let (axial, traverse) = (c * dx + s * dy, -s * dx + c * dy);
    let r = params.mosaic.resolution_m;
    let turned = crate::geometry::angle_diff(from_from_to.theta, seed.theta);
    if axial.abs() > g.axial_m - 2.0 * r
        || traverse.abs() > g.traverse_m - 2.0 * r
        || turned.abs() > g.rot_rad
    {
        return Err("the best fit is at the edge of the search window".into());
    }
    let [sigma_along, sigma_across, sigma_heading] = relative_sigmas(&aligned, map, &from_from_to);
    if !(sigma_along.is_finite() && sigma_across.is_finite() && sigma_heading.is_finite()) {
        return Err("featureless: the fit has no sharp minimum".into());
    }
    let span = from_from_to.x.hypot(from_from_to.y);
    // The relief's error is a scaling of the motion: across it, with the affine step,
    // only the fit's own.
    let sigma_m = sigma_along
        .max(sigma_across)
        .max(SIGMA_FLOOR_M + SIGMA_PER_M * span);
    let sigma_across_m = if g.affine {
        sigma_across.max(SIGMA_FLOOR_M)
    } else {
        sigma_m
    };
    let mut registered = Registered {
        from_from_to,
        sigma_m,
        sigma_across_m,
        sigma_rad: sigma_heading.max(TURN_SIGMA_FLOOR_RAD),
        confidence,
        score: aligned.residual_rms,
        depth_step: None,
        searched,
        fit_sigma: [sigma_along, sigma_across, sigma_heading],
    };
    if g.affine || g.relief {
        affine_correction(&mut registered, &aligned, map, frame, camera, params);
    }
    Ok(registered)
}

/// The fallback: the refinement's exhaustive search over the window, and the direct
/// alignment from its fit.
fn search_and_align(
    map: &FrameMap,
    frame: &FrameMap,
    image: &GrayImage,
    camera: &Camera,
    seed: Pose2,
    params: &Params,
) -> Result<Found, String> {
    let search = search_params(params);
    let fit = refine(
        map.refine_level(),
        params.mosaic.resolution_m,
        image,
        camera,
        seed,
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
    let pivot = map.pivot();
    let start = direct::Warp::of_world(&fit.refined.inverse(), pivot);
    let aligned = direct::align(&map.grids, &frame.grids, start, 1)
        .filter(|a| a.converged)
        .ok_or_else(|| "featureless: the fit has no sharp minimum".to_string())?;
    let refined = aligned.warp.in_world(pivot).inverse();
    if refined.distance(&fit.refined) > 4.0 * params.mosaic.resolution_m {
        return Err("ambiguous: the direct alignment leaves the search's fit".into());
    }
    Ok(Found::Searched(aligned, fit.confidence))
}

/// The standard deviations of a registration along the motion, across it (metres) and
/// of its heading (radians), from the alignment's covariance.
fn relative_sigmas(aligned: &direct::Aligned, map: &FrameMap, from_from_to: &Pose2) -> [f64; 3] {
    // The vehicle is at `moved⁻¹`: a turn `dθ` and shift `dt` of the warp about the
    // map's camera `o` move it by `-(dt + dθ J (p - o))` and turn it by `-dθ`.
    let [ox, oy] = map.pivot();
    let (px, py) = (from_from_to.x - ox, from_from_to.y - oy);
    // Rows: the vehicle's x, y (world) and heading; columns: the warp's θ, tx, ty.
    let jac = [[py, -1.0, 0.0], [-px, 0.0, -1.0], [-1.0, 0.0, 0.0]];
    let cov = &aligned.covariance;
    let mut world = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            world[a][b] = (0..3)
                .map(|i| {
                    (0..3)
                        .map(|j| jac[a][i] * cov[i][j] * jac[b][j])
                        .sum::<f64>()
                })
                .sum();
        }
    }
    // Along and across the motion, in the map vehicle's frame.
    let d = from_from_to.x.hypot(from_from_to.y);
    let heading = if d > 1e-9 {
        from_from_to.y.atan2(from_from_to.x)
    } else {
        0.0
    };
    let (c, s) = (heading.cos(), heading.sin());
    let var = |u: [f64; 2]| {
        u[0] * u[0] * world[0][0] + 2.0 * u[0] * u[1] * world[0][1] + u[1] * u[1] * world[1][1]
    };
    [
        var([c, s]).max(0.0).sqrt(),
        var([-s, c]).max(0.0).sqrt(),
        world[2][2].max(0.0).sqrt(),
    ]
}

/// The affine misfit's turn of the heading (which the ceiling's relief cannot bias)
/// and its depth step, with `register.affine` and `register.relief`.
fn affine_correction(
    registered: &mut Registered,
    aligned: &direct::Aligned,
    map: &FrameMap,
    frame: &FrameMap,
    camera: &Camera,
    params: &Params,
) {
    let Some(misfit) = direct::affine_misfit(&map.grids, &frame.grids, aligned) else {
        return;
    };
    // "World" here is the map vehicle's frame.
    let world_from_camera = registered.from_from_to * camera.vehicle_from_camera;
    let [ox, oy] = map.pivot();
    let t_world = [world_from_camera.x - ox, world_from_camera.y - oy];
    if params.register.relief {
        let h = camera.ceiling_distance_m;
        registered.depth_step = misfit.stretch(t_world).map(|stretch| DepthStep {
            metres: -h * stretch,
            sigma_m: h * misfit.sigma_linear,
        });
    }
    if params.register.affine
        && let Some(rotation) = misfit.rotation(t_world)
    {
        // The camera turned about the misfit's centre by the rotation; the shift is
        // left to the rigid fit.
        let (dx, dy) = (
            world_from_camera.x - misfit.centre[0],
            world_from_camera.y - misfit.centre[1],
        );
        let moved = Pose2::new(
            world_from_camera.x - rotation * dy,
            world_from_camera.y + rotation * dx,
            world_from_camera.theta + rotation,
        );
        registered.from_from_to = moved * camera.vehicle_from_camera.inverse();
        registered.sigma_rad = misfit.sigma_linear.max(TURN_SIGMA_FLOOR_RAD);
    }
}

/// The seed of a pair: `to`'s vehicle in `from`'s. For the next frames of one camera
/// it is odometry's relative pose (no anchor changes it); across passes, where
/// odometry has drifted, the guessed poses' relative pose, rounded to [`SEED_STEP_M`]
/// and [`SEED_STEP_RAD`] so that an anchor moved by millimetres leaves it, and the
/// registration remembered for it, as they were.
pub fn seed_of(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    p: &Pair,
) -> Option<Pose2> {
    let (a, b) = (survey.frames.get(p.from)?, survey.frames.get(p.to)?);
    if !p.loop_closure
        && let (Some(oa), Some(ob)) = (a.odom, b.odom)
    {
        return Some(oa.between(&ob));
    }
    let guess = |i: usize| world_from_vehicle_guess.get(i).copied().flatten();
    let s = guess(p.from)?.between(&guess(p.to)?);
    let round = |v: f64, step: f64| (v / step).round() * step;
    Some(Pose2::new(
        round(s.x, SEED_STEP_M),
        round(s.y, SEED_STEP_M),
        round(s.theta, SEED_STEP_RAD),
    ))
}

/// Steps a loop closure's seed is rounded to: far inside the search window.
pub const SEED_STEP_M: f64 = 0.01;
pub const SEED_STEP_RAD: f64 = 0.001;

/// The pairs in the order they are registered and reported: grouped by `from` frame,
/// those in time order.
fn in_registration_order(survey: &Survey, pairs: &[Pair]) -> Vec<(usize, Vec<Pair>)> {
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
    by_from
}

/// Each pair's key in the store ([`store`]): `None` where an image cannot be read or
/// the pair has no seed (it is registered, and fails, afresh).
fn pair_keys(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
) -> Vec<Option<store::Key>> {
    let cameras = &survey.manifest.cameras;
    let flat_frames: Vec<Vec<usize>> = (0..cameras.len())
        .map(|c| {
            if params.register.flat_field {
                flat_field::frames_of_camera(survey, c)
            } else {
                Vec::new()
            }
        })
        .collect();
    let mut frames: Vec<usize> = pairs
        .iter()
        .flat_map(|p| [p.from, p.to])
        .chain(flat_frames.iter().flatten().copied())
        .collect();
    frames.sort_unstable();
    frames.dedup();
    let content: HashMap<usize, Option<store::Key>> = frames
        .par_iter()
        .map(|&i| {
            let hash = survey
                .frames
                .get(i)
                .and_then(|f| store::content_hash(&survey.image_path(f)));
            (i, hash)
        })
        .collect();
    let flat_keys: Vec<store::Key> = flat_frames
        .iter()
        .map(|picked| {
            let mut h = store::KeyHasher::new("flat field");
            for i in picked {
                match content.get(i).copied().flatten() {
                    Some(c) => h.part(&c),
                    None => h.part(b"unreadable"),
                };
            }
            h.finish()
        })
        .collect();
    let mut parameters = store::KeyHasher::new("parameters");
    parameters.part(
        format!(
            "{:?}\n{:?}\n{:?}",
            params.mosaic, params.register, params.refine
        )
        .as_bytes(),
    );
    let parameters = parameters.finish();
    let frame_keys: HashMap<usize, store::Key> = frames
        .iter()
        .filter_map(|&i| {
            let f = survey.frames.get(i)?;
            let camera = cameras.get(f.camera)?;
            let mut h = store::KeyHasher::new("frame");
            h.part(&content.get(&i).copied().flatten()?)
                .part(format!("{camera:?}").as_bytes())
                .part(flat_keys.get(f.camera)?);
            if !survey.masks.is_empty()
                && let Some(pose) = world_from_vehicle_guess.get(i).copied().flatten()
            {
                let masks = no_match_in_vehicle(&survey.masks, f.level.as_deref(), &pose, camera);
                if !masks.is_empty() {
                    h.part(format!("{masks:?}").as_bytes());
                }
            }
            Some((i, h.finish()))
        })
        .collect();
    pairs
        .iter()
        .map(|p| {
            let seed = seed_of(survey, world_from_vehicle_guess, p)?;
            let mut h = store::KeyHasher::new("pair");
            h.part(&parameters)
                .part(frame_keys.get(&p.from)?)
                .part(frame_keys.get(&p.to)?)
                .pose(&seed);
            Some(h.finish())
        })
        .collect()
}

/// Registers every pair, in parallel, `from` frames in time order in chunks (so only a
/// chunk's images are held at once); with a `store`, the pairs it remembers are taken
/// from it (and the ones registered added), with the report a fresh registration
/// gives, bit for bit. `progress(done, total)` is called as pairs finish.
pub fn register_pairs(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    pairs: &[Pair],
    params: &Params,
    store: Option<&RegistrationStore>,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> RegistrationReport {
    let start = std::time::Instant::now();
    let ordered = in_registration_order(survey, pairs);
    let flat: Vec<Pair> = ordered
        .iter()
        .flat_map(|(_, ps)| ps.iter().copied())
        .collect();
    let keys = match store {
        Some(_) => pair_keys(survey, world_from_vehicle_guess, &flat, params),
        None => vec![None; flat.len()],
    };
    let mut outcomes: HashMap<(usize, usize), store::Outcome> = HashMap::new();
    if let Some(store) = store {
        for (p, key) in flat.iter().zip(&keys) {
            if let Some(o) = key.as_ref().and_then(|k| store.get(k)) {
                outcomes.insert((p.from, p.to), o);
            }
        }
    }
    let remembered = outcomes.len();
    let done = AtomicUsize::new(remembered);
    if remembered > 0 {
        progress(remembered, flat.len());
    }
    let missing: Vec<(usize, Vec<Pair>)> = ordered
        .iter()
        .map(|(a, ps)| {
            let left: Vec<Pair> = ps
                .iter()
                .filter(|p| !outcomes.contains_key(&(p.from, p.to)))
                .copied()
                .collect();
            (*a, left)
        })
        .filter(|(_, ps)| !ps.is_empty())
        .collect();
    if !missing.is_empty() {
        let computed = register_afresh(
            survey,
            world_from_vehicle_guess,
            &missing,
            params,
            &|| progress(done.fetch_add(1, Ordering::Relaxed) + 1, flat.len()),
            cancel,
        );
        let key_of: HashMap<(usize, usize), store::Key> = flat
            .iter()
            .zip(&keys)
            .filter_map(|(p, k)| Some(((p.from, p.to), (*k)?)))
            .collect();
        for (p, outcome) in computed {
            // An unreadable image is not the registration's outcome: never remembered.
            if let (Some(store), Some(key)) = (store, key_of.get(&(p.from, p.to))) {
                store.insert(*key, outcome.clone());
            }
            outcomes.insert((p.from, p.to), outcome);
        }
    }
    let mut report = RegistrationReport::default();
    for p in &flat {
        match outcomes.remove(&(p.from, p.to)) {
            Some(Ok(r)) => report.edges.push(Registration {
                pair: *p,
                from_from_to: r.from_from_to,
                sigma_m: r.sigma_m,
                sigma_across_m: r.sigma_across_m,
                sigma_rad: r.sigma_rad,
                confidence: r.confidence,
                score: r.score,
                depth_step: r.depth_step,
            }),
            Some(Err(reason)) => report.failed.push(Unregistered { pair: *p, reason }),
            // Cancelled before it was registered.
            None => {}
        }
    }
    report.seconds = start.elapsed().as_secs_f64();
    report.remembered = remembered;
    report
}

/// Registers the pairs `by_from` (grouped by `from` frame, in order), chunk by chunk;
/// `one_done` is called as each finishes. Pairs a cancel stopped are left out.
fn register_afresh(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    by_from: &[(usize, Vec<Pair>)],
    params: &Params,
    one_done: &(dyn Fn() + Sync),
    cancel: &AtomicBool,
) -> Vec<(Pair, store::Outcome)> {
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
                .then(|| {
                    flat_field::of_frames(survey, &flat_field::frames_of_camera(survey, camera))
                })
                .flatten()
        })
        .collect();
    let mut out = Vec::new();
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
        let images: HashMap<usize, Arc<GrayImage>> = needed
            .par_iter()
            .filter_map(|&i| {
                let frame = &survey.frames[i];
                let flat = flats.get(frame.camera).and_then(|f| f.as_ref());
                let image = crate::imageio::load_gray(&survey.image_path(frame)).ok()?;
                Some((
                    i,
                    Arc::new(match flat {
                        Some(f) => f.flattened(&image),
                        None => image,
                    }),
                ))
            })
            .collect();
        // Every frame of the chunk prepared once, for each pair it is in.
        let maps: HashMap<usize, FrameMap> = needed
            .par_iter()
            .filter_map(|&i| {
                let frame = &survey.frames[i];
                let image = images.get(&i)?;
                let camera = survey.manifest.cameras.get(frame.camera)?;
                let no_match = match world_from_vehicle_guess.get(i).copied().flatten() {
                    Some(pose) if !survey.masks.is_empty() => {
                        no_match_in_vehicle(&survey.masks, frame.level.as_deref(), &pose, camera)
                    }
                    _ => Vec::new(),
                };
                let map = FrameMap::new(
                    image,
                    camera,
                    tables.get(frame.camera)?,
                    &params.mosaic,
                    &no_match,
                );
                Some((i, map))
            })
            .collect();
        let chunk_pairs: Vec<Pair> = chunk
            .iter()
            .flat_map(|(_, ps)| ps.iter().copied())
            .collect();
        let outcomes: Vec<(Pair, store::Outcome)> = chunk_pairs
            .par_iter()
            .map(|p| {
                let frame_b = &survey.frames[p.to];
                let out = match (
                    maps.get(&p.from),
                    maps.get(&p.to),
                    images.get(&p.to),
                    survey.manifest.cameras.get(frame_b.camera),
                    seed_of(survey, world_from_vehicle_guess, p),
                ) {
                    (Some(map), Some(frame), Some(image), Some(camera), Some(seed)) => {
                        register(map, frame, image, camera, seed, params)
                    }
                    _ => Err("its image cannot be read".into()),
                };
                one_done();
                (*p, out)
            })
            .collect();
        out.extend(outcomes);
    }
    out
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
    /// Wall time per pair on all cores, milliseconds (the remembered pairs count).
    pub ms_per_pair: f64,
    /// Pairs taken from the registrations a previous build remembered.
    pub remembered: usize,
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
        remembered: report.remembered,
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
        let map = FrameMap::new(&frames[0], &camera, &table, &params.mosaic, &[]);
        (camera, frames, params, map)
    }

    /// Where [`map_and_frames`]'s map frame is.
    const MAP_POSE: Pose2 = Pose2 {
        x: 3.0,
        y: 0.2,
        theta: 0.0,
    };

    /// Registers `image` at `guess` against `map` (at [`MAP_POSE`]).
    fn register_at(
        map: &FrameMap,
        image: &GrayImage,
        camera: &Camera,
        guess: Pose2,
        params: &Params,
    ) -> Result<Registered, String> {
        let table = ProjectionTable::new(camera, params.mosaic.resolution_m * 4.0);
        let frame = FrameMap::new(image, camera, &table, &params.mosaic, &[]);
        register(map, &frame, image, camera, MAP_POSE.between(&guess), params)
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
            let Registered {
                from_from_to,
                sigma_m,
                sigma_rad,
                confidence,
                ..
            } = register_at(&map, &frames[k], &camera, guess, &params).unwrap();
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

    /// Registrations of rendered frames 0.5 m apart on a flat back (each to its next
    /// two), guessed 3 cm and 0.3° off where the map frame is exact: their errors
    /// against the truth, and the errors in units of the fit's own sigmas.
    fn flat_back_registrations(lens: crate::simulate::SimLens) -> (Vec<f64>, [f64; 3]) {
        use crate::simulate::{SimConfig, render_drift_frames_of};
        let config = SimConfig {
            seed: 7,
            lens,
            ceiling_relief_m: 0.0,
            ..SimConfig::default()
        };
        let (camera, frames) = render_drift_frames_of(&config, 14, 0.5, Vec::new());
        let (_, spread) = render_drift_frames_of(&config, 12, 2.5, Vec::new());
        let field = flat_field::mean_of(&spread).unwrap();
        let images: Vec<GrayImage> = frames.iter().map(|f| field.flattened(f)).collect();
        let params = Params::default();
        let table = ProjectionTable::new(&camera, params.mosaic.resolution_m * 4.0);
        let truth = |i: usize| Pose2::new(3.0 + i as f64 * 0.5, 0.2, 0.0);
        let guess = |i: usize| {
            let t = truth(i);
            if i.is_multiple_of(3) {
                t
            } else {
                Pose2::new(t.x + 0.03, t.y - 0.01, 0.005)
            }
        };
        let maps: Vec<FrameMap> = images
            .iter()
            .map(|image| FrameMap::new(image, &camera, &table, &params.mosaic, &[]))
            .collect();
        let (mut errors, mut normalised) = (Vec::new(), [Vec::new(), Vec::new(), Vec::new()]);
        for a in 0..images.len() {
            for b in a + 1..(a + 3).min(images.len()) {
                let seed = guess(a).between(&guess(b));
                let r = register(&maps[a], &maps[b], &images[b], &camera, seed, &params).unwrap();
                let t = truth(a).between(&truth(b));
                errors.push(r.from_from_to.distance(&t));
                let [along, across, heading] = r.fit_sigma;
                // The motion is along the map vehicle's x.
                normalised[0].push((r.from_from_to.x - t.x) / along);
                normalised[1].push((r.from_from_to.y - t.y) / across);
                normalised[2].push(angle_diff(r.from_from_to.theta, t.theta) / heading);
            }
        }
        let rms = |v: &Vec<f64>| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        (errors, normalised.map(|v| rms(&v)))
    }

    #[test]
    fn flat_back_registrations_are_a_fraction_of_a_millimetre_with_honest_sigmas() {
        for lens in [
            crate::simulate::SimLens::Pinhole,
            crate::simulate::SimLens::Fisheye,
        ] {
            let (errors, normalised) = flat_back_registrations(lens);
            let stats = crate::evaluate::Stats::of(&errors).unwrap();
            let max = errors.iter().copied().fold(0.0, f64::max);
            println!(
                "{lens:?}: {} pairs, median {:.3} mm, max {:.3} mm; sigma-normalised RMS along {:.2}, across {:.2}, heading {:.2}",
                errors.len(),
                stats.median * 1e3,
                max * 1e3,
                normalised[0],
                normalised[1],
                normalised[2]
            );
            assert!(stats.median < 0.4e-3 && max < 1e-3, "{stats:?}, max {max}");
            for n in normalised {
                assert!((0.5..2.0).contains(&n), "{normalised:?}");
            }
        }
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

    /// The sample copied where its images can be changed, with its guessed poses and a
    /// few of its candidate pairs: six of the next frames, and two seeded as loop
    /// closures are (the sample drives no loop).
    fn sample_pairs() -> (tempfile::TempDir, Survey, Vec<Option<Pose2>>, Vec<Pair>) {
        let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sample-survey");
        let dir = tempfile::tempdir().unwrap();
        for sub in ["", "images"] {
            std::fs::create_dir_all(dir.path().join(sub)).unwrap();
            for entry in std::fs::read_dir(from.join(sub)).unwrap().flatten() {
                if entry.path().is_file() {
                    std::fs::copy(entry.path(), dir.path().join(sub).join(entry.file_name()))
                        .unwrap();
                }
            }
        }
        let survey = Survey::load(dir.path()).unwrap();
        let guess = crate::anchors::solve_reference_poses(
            &survey.frames,
            &survey.all_anchors(),
            &Default::default(),
        )
        .world_from_vehicle;
        let all = candidate_pairs(&survey, &guess, &Default::default());
        let mut pairs: Vec<Pair> = all.iter().take(6).copied().collect();
        pairs.extend(all.iter().skip(20).step_by(2).take(2).map(|p| Pair {
            loop_closure: true,
            ..*p
        }));
        assert_eq!(pairs.len(), 8);
        (dir, survey, guess, pairs)
    }

    #[test]
    fn only_the_pairs_whose_inputs_changed_are_registered_again() {
        let (dir, mut survey, guess, pairs) = sample_pairs();
        let params = Params::default();
        let store = RegistrationStore::new();
        let cancel = AtomicBool::new(false);
        // How many pairs each call registers (not taken from the store).
        let register = |survey: &Survey, guess: &[Option<Pose2>], params: &Params| {
            let before = store.misses();
            let report = register_pairs(
                survey,
                guess,
                &pairs,
                params,
                Some(&store),
                &|_, _| {},
                &cancel,
            );
            (store.misses() - before, report)
        };
        let edges = |r: &RegistrationReport| format!("{:?} {:?}", r.edges, r.failed);
        let (computed, fresh) = register(&survey, &guess, &params);
        assert_eq!((computed, fresh.remembered), (8, 0));
        assert!(fresh.edges.len() >= 6, "{:?}", fresh.failed);
        // Unchanged: every pair remembered, the report bit for bit the fresh one's, in
        // the same order.
        let (computed, again) = register(&survey, &guess, &params);
        assert_eq!((computed, again.remembered), (0, 8));
        assert_eq!(edges(&again), edges(&fresh));
        let without = register_pairs(&survey, &guess, &pairs, &params, None, &|_, _| {}, &cancel);
        assert_eq!(edges(&without), edges(&fresh));
        // An anchor moved by 2 mm (every guessed pose moves): the next frames are seeded
        // by odometry and the loop closures by rounded guesses, so nothing is
        // registered again.
        let mut anchors = survey.all_anchors();
        anchors[0].pose.x += 0.002;
        let moved =
            crate::anchors::solve_reference_poses(&survey.frames, &anchors, &Default::default())
                .world_from_vehicle;
        assert_ne!(moved, guess);
        assert_eq!(register(&survey, &moved, &params).0, 0);
        // A parameter changed: every pair again.
        let mut other = params.clone();
        other.register.affine = !other.register.affine;
        assert_eq!(register(&survey, &guess, &other).0, 8);
        // An image changed on disk under the same name: its pairs only.
        let changed = pairs[0].to;
        let image = dir.path().join(&survey.frames[changed].image);
        let mut bytes = std::fs::read(&image).unwrap();
        let last = bytes.len() - 3;
        bytes[last] ^= 1;
        std::fs::write(&image, bytes).unwrap();
        let with_it = pairs
            .iter()
            .filter(|p| p.from == changed || p.to == changed)
            .count();
        assert!(with_it >= 2);
        assert_eq!(register(&survey, &guess, &params).0, with_it);
        // A no-match mask over one frame's footprint: that frame's pairs only.
        let masked = pairs[4].from;
        let at = guess[masked].unwrap();
        let ring = vec![
            [at.x - 0.2, at.y - 0.2],
            [at.x + 0.2, at.y - 0.2],
            [at.x + 0.2, at.y + 0.2],
            [at.x - 0.2, at.y + 0.2],
            [at.x - 0.2, at.y - 0.2],
        ];
        survey.data.masks.push(crate::survey::Mask {
            kind: crate::survey::MaskKind::NoMatch,
            level: None,
            rings: vec![ring],
        });
        let camera = &survey.manifest.cameras[0];
        let near_it = |i: usize| {
            !no_match_in_vehicle(&survey.masks, None, &guess[i].unwrap(), camera).is_empty()
        };
        assert!(near_it(masked));
        let expected = pairs
            .iter()
            .filter(|p| near_it(p.from) || near_it(p.to))
            .count();
        assert!((2..8).contains(&expected), "{expected}");
        assert_eq!(register(&survey, &guess, &params).0, expected);
        // The camera changed: every pair of it (the sample has one).
        survey.data.manifest.cameras[0].ceiling_distance_m += 0.01;
        assert_eq!(register(&survey, &guess, &params).0, 8);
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
        let map = FrameMap::new(&flat, &camera, &table, &params.mosaic, &[]);
        let got = register_at(&map, &flat, &camera, Pose2::new(3.5, 0.2, 0.0), &params);
        assert!(got.is_err(), "{got:?}");
    }

    #[test]
    fn a_fit_at_the_window_edge_gives_no_edge() {
        let (camera, frames, params, map) = map_and_frames(0.5);
        // The guess is 0.6 m off, twice the window's half-range: the true pose is
        // outside, and the best fit inside sits on its edge or is ambiguous.
        let got = register_at(
            &map,
            &frames[1],
            &camera,
            Pose2::new(4.1, 0.2, 0.0),
            &params,
        );
        assert!(got.is_err(), "{got:?}");
    }
}
