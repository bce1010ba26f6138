//! Registration of one pair of reference frames: each frame prepared once in its own
//! vehicle's frame ([`FrameMap`]), and a pair aligned from its seed by [`direct`], with
//! the refinement's exhaustive search as the fallback where the seed is far off; the
//! sigmas from the alignment's Hessian, and the heading turned by the affine misfit.

use super::{
    DepthStep, REGISTER_PATCH_M, Registered, SIGMA_FLOOR_M, SIGMA_PER_M, TURN_SIGMA_FLOOR_RAD,
    direct,
};
use crate::camera::Camera;
use crate::geometry::Pose2;
use crate::grid::PixelRect;
use crate::imageio::GrayImage;
use crate::params::{MosaicParams, Params, RefineParams};
use crate::preprocess::ProjectionTable;
use crate::refine::{RefineLevel, SearchOptions, refine};

/// The refinement parameters a registration searches with: the registration's window
/// around the guess, the reference frames' gain for the frame being registered.
pub(super) fn search_params(params: &Params) -> RefineParams {
    RefineParams {
        gamma_q: params.mosaic.gamma_r,
        axial_m: params.register.axial_m,
        traverse_m: params.register.traverse_m,
        rot_rad: params.register.rot_rad,
        rot_step_rad: params.register.rot_step_rad,
        // The registration's gate is the spec's ratio, whatever the queries' is.
        confidence: crate::params::ConfidenceKind::Ratio,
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
        Self::prepared(
            image,
            table,
            camera.vehicle_from_camera,
            mosaic,
            None,
            no_match,
        )
    }

    /// A frame seen from `world_from_camera`, projected onto `back` (the plane where
    /// `None`), its pixels inside `no_match` left out, on the crop a frame is kept on.
    fn prepared(
        image: &GrayImage,
        table: &ProjectionTable,
        world_from_camera: Pose2,
        mosaic: &MosaicParams,
        back: Option<crate::preprocess::Back<'_>>,
        no_match: &[crate::survey::Mask],
    ) -> FrameMap {
        let r = mosaic.resolution_m;
        let mut prepared = crate::preprocess::prepare_frame_on_back(
            image,
            table,
            &world_from_camera,
            r,
            mosaic.l_patch,
            mosaic.gamma_r,
            Some(direct::crop_rect(&world_from_camera, r, REGISTER_PATCH_M)),
            back,
            None,
        );
        leave_out(&mut prepared, no_match, r);
        let grids = direct::FrameGrids::new(&prepared, world_from_camera, r, REGISTER_PATCH_M);
        FrameMap {
            grids,
            prepared,
            level: std::sync::OnceLock::new(),
        }
    }

    /// The map's mosaic `level` around a camera at `world_from_camera`, as the frame a
    /// later run's frame is registered against (the grids' "world" is the map's): its
    /// pixels where the map holds an agreed value (`V` and a non-zero weight; a
    /// contested pixel is neutral grey, not the ceiling), on the crop a frame is kept on.
    pub fn of_map(level: &RefineLevel, world_from_camera: Pose2, r: f64) -> FrameMap {
        let rect = direct::crop_rect(&world_from_camera, r, REGISTER_PATCH_M);
        let (w, h) = (rect.width as usize, rect.height as usize);
        let mut value = vec![0u8; w * h];
        let mut valid = vec![0u8; w * h];
        let l = &level.layers;
        let map_rect = PixelRect {
            c0: level.c0,
            q0: level.q0,
            width: l.width,
            height: l.height,
        };
        let overlap = rect.intersect(&map_rect);
        let (lw, ow) = (l.width as usize, overlap.width as usize);
        for q in overlap.q0..overlap.q0 + overlap.height as i64 {
            let i = (q - level.q0) as usize * lw + (overlap.c0 - level.c0) as usize;
            let j = (q - rect.q0) as usize * w + (overlap.c0 - rect.c0) as usize;
            let (Some(m), Some(v), Some(weight)) =
                (l.m.get(i..i + ow), l.v.get(i..i + ow), l.w.get(i..i + ow))
            else {
                continue;
            };
            for ((out, seen), ((&m, &v), &weight)) in value[j..j + ow]
                .iter_mut()
                .zip(&mut valid[j..j + ow])
                .zip(m.iter().zip(v).zip(weight))
            {
                if v != 0 && weight > 0 {
                    *out = m;
                    *seen = 1;
                }
            }
        }
        let prepared = crate::preprocess::PreparedFrame { rect, value, valid };
        let grids = direct::FrameGrids::new(&prepared, world_from_camera, r, REGISTER_PATCH_M);
        FrameMap {
            grids,
            prepared,
            level: std::sync::OnceLock::new(),
        }
    }

    /// `image` preprocessed as a reference frame at `world_from_vehicle` in the map's
    /// world, projected onto the back's `relief` there (spec §4.3.1): the frame a later
    /// run registers against a map that has its relief. The grids' "world" is the
    /// map's, so the seed against [`FrameMap::of_map`] is the identity.
    pub fn on_back(
        image: &GrayImage,
        camera: &Camera,
        table: &ProjectionTable,
        world_from_vehicle: &Pose2,
        relief: &crate::relief::Relief,
        mosaic: &MosaicParams,
        no_match: &[crate::survey::Mask],
    ) -> FrameMap {
        let back = crate::preprocess::Back {
            relief,
            ceiling_distance_m: camera.ceiling_distance_m,
        };
        let world_from_camera = *world_from_vehicle * camera.vehicle_from_camera;
        Self::prepared(
            image,
            table,
            world_from_camera,
            mosaic,
            Some(back),
            no_match,
        )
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
        // The grids' "world" is the vehicle's frame.
        let c = &self.grids.world_from_camera;
        [c.x, c.y]
    }
}

/// Marks the pixels of `prepared` inside the `masks` (in the grid's own frame) unseen.
fn leave_out(
    prepared: &mut crate::preprocess::PreparedFrame,
    masks: &[crate::survey::Mask],
    r: f64,
) {
    let rect = prepared.rect;
    let valid = &mut prepared.valid;
    crate::survey::curation::for_pixels_inside(
        masks.iter(),
        r,
        (rect.c0, rect.q0),
        (rect.width as usize, rect.height as usize),
        |i| {
            if let Some(x) = valid.get_mut(i) {
                *x = 0;
            }
        },
    );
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
    register_from(map, frame, Some(image), camera, seed, params)
}

/// [`register`] without the exhaustive search: where the direct alignment from the
/// seed is not the best explanation inside the window, the error says so. For a seed
/// that is already a fit (a later run's frame found on the map by the refinement).
pub fn register_near(
    map: &FrameMap,
    frame: &FrameMap,
    camera: &Camera,
    seed: Pose2,
    params: &Params,
) -> Result<Registered, String> {
    register_from(map, frame, None, camera, seed, params)
}

/// [`register`], with the exhaustive search as the fallback where `image` is given.
fn register_from(
    map: &FrameMap,
    frame: &FrameMap,
    image: Option<&GrayImage>,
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
    let found = match (direct, image) {
        (Some(found), _) => found,
        (None, Some(image)) => search_and_align(map, frame, image, camera, seed, params)?,
        (None, None) => {
            return Err(
                "no direct alignment from the seed: it did not converge, or a rival fits as well"
                    .into(),
            );
        }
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

#[cfg(test)]
mod tests {
    use super::super::flat_field;
    use super::*;
    use crate::geometry::angle_diff;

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

    /// `image` made harder by `edit`, registered at a guess 3 cm and 0.3° off against
    /// the map: no edge, or an edge whose sigma covers its error (three sigmas).
    fn no_edge_or_an_honest_one(edit: impl Fn(&GrayImage) -> GrayImage, what: &str) {
        let (camera, frames, params, map) = map_and_frames(0.5);
        let hard = edit(&frames[1]);
        let guess = Pose2::new(3.53, 0.19, 0.005);
        match register_at(&map, &hard, &camera, guess, &params) {
            Err(why) => println!("{what}: no edge ({why})"),
            Ok(r) => {
                let error_m = r.from_from_to.distance(&Pose2::new(0.5, 0.0, 0.0));
                let error_rad = angle_diff(r.from_from_to.theta, 0.0).abs();
                println!(
                    "{what}: error {:.2} mm within sigma {:.2} mm, {:.3}° within {:.3}°",
                    error_m * 1e3,
                    r.sigma_m * 1e3,
                    error_rad.to_degrees(),
                    r.sigma_rad.to_degrees()
                );
                assert!(
                    error_m < 3.0 * r.sigma_m && error_rad < 3.0 * r.sigma_rad,
                    "{what}: a confident wrong edge: {} mm off with a sigma of {} mm",
                    error_m * 1e3,
                    r.sigma_m * 1e3
                );
            }
        }
    }

    #[test]
    fn a_blown_out_frame_gives_no_edge_or_an_honest_one() {
        // Six times the exposure: most of the frame clips at white.
        no_edge_or_an_honest_one(
            |f| GrayImage {
                data: f
                    .data
                    .iter()
                    .map(|&v| (v as u32 * 6).min(255 << 8) as u16)
                    .collect(),
                ..f.clone()
            },
            "blown out",
        );
    }

    #[test]
    fn a_motion_blurred_frame_gives_no_edge_or_an_honest_one() {
        // Smears along the drive (image u, the vehicle's forward axis) of 7 and 25
        // pixels, about 5 and 20 cm on the back at this lens and height.
        for half in [3usize, 12] {
            no_edge_or_an_honest_one(
                |f| {
                    let (w, h) = (f.width as usize, f.height as usize);
                    let mut out = f.clone();
                    for row in 0..h {
                        let line = &f.data[row * w..(row + 1) * w];
                        for col in 0..w {
                            let (lo, hi) = (col.saturating_sub(half), (col + half + 1).min(w));
                            let sum: u32 = line[lo..hi].iter().map(|&v| v as u32).sum();
                            out.data[row * w + col] = (sum / (hi - lo) as u32) as u16;
                        }
                    }
                    out
                },
                &format!("motion blur of {} px", 2 * half + 1),
            );
        }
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
