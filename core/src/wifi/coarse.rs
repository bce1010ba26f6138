//! The coarse stage of the two-stage pipeline: each query frame's pose from Wi-Fi.
//!
//! One scan places the receiver near a node, metres off and without a heading. The
//! query run's odometry is precise over tens of metres, so the scans of a time window
//! around a query are aligned with its odometry (a rigid 2-D fit of odometry onto the
//! scans' probability-weighted positions, with outliers trimmed); the query's odometry
//! pose through that fit is its coarse pose, heading included, and the fit's residual
//! sets how wide the refinement must search. A query without odometry takes the
//! positions of the scans heard within seconds of it, snapped to the nearest edge of
//! the pose graph, with the edge's heading in both directions (the refinement tries
//! each) and a window as wide as those scans scatter.

use super::{ScanLikelihood, WifiScene};
use crate::geometry::{Pose2, wrap_angle};
use crate::survey::{Frame, PoseGraph, Role, SurveyData};
use std::collections::HashMap;

/// How Wi-Fi coarse poses are formed.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct WifiCoarseOptions {
    /// Scans within this many seconds of a query take part in its fit.
    pub window_s: f64,
    /// Nodes averaged (by probability) into a scan's position.
    pub top_nodes: usize,
    /// Fewest scans a fit needs.
    pub min_scans: usize,
    /// Shortest odometry baseline (metres) over which a heading can be fitted.
    pub min_baseline_m: f64,
    /// The refinement window is this many residual spreads wide, clamped below.
    pub window_sigmas: f64,
    /// The narrowest refinement window: axial, traverse (m) and heading (rad) half-widths.
    pub min_axial_m: f64,
    pub min_traverse_m: f64,
    pub min_rot_rad: f64,
    /// The widest, so that a bad fit cannot make a query search the whole mine.
    pub max_axial_m: f64,
    pub max_traverse_m: f64,
    pub max_rot_rad: f64,
}

impl Default for WifiCoarseOptions {
    fn default() -> Self {
        Self {
            window_s: 30.0,
            top_nodes: 3,
            min_scans: 5,
            min_baseline_m: 10.0,
            window_sigmas: 2.5,
            min_axial_m: 1.5,
            // The vehicle's offset from the centreline is not averaged away by more
            // scans: traverse is never searched narrower than this.
            min_traverse_m: 1.0,
            min_rot_rad: 3f64.to_radians(),
            max_axial_m: 4.0,
            max_traverse_m: 1.5,
            max_rot_rad: 8f64.to_radians(),
        }
    }
}

/// One query's Wi-Fi coarse pose and the search window it calls for.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct WifiCoarse {
    pub pose: Pose2,
    /// Scans in the fit (after trimming).
    pub scans_used: usize,
    /// RMS distance between the fitted odometry and the scans' positions, metres.
    pub residual_m: f64,
    /// Search half-widths for the refinement.
    pub axial_m: f64,
    pub traverse_m: f64,
    pub rot_rad: f64,
    /// The heading is a gallery's direction, not the vehicle's (a query without
    /// odometry): the refinement tries it and its reverse.
    pub either_direction: bool,
}

/// Why a query has no Wi-Fi coarse pose.
#[derive(Clone, Debug, PartialEq)]
pub enum WifiCoarseMiss {
    NoOdometry,
    /// No odometry, and no scan with a known AP within [`SCAN_FALLBACK_S`] of the frame.
    NoScanNearby,
    /// No odometry, and the scans' position is further than the snap radius from any
    /// edge of the pose graph on its level: no gallery to take a heading from.
    NoGalleryNearby,
    TooFewScans {
        available: usize,
        needed: usize,
    },
    ShortBaseline {
        baseline_m: f64,
    },
}

impl std::fmt::Display for WifiCoarseMiss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WifiCoarseMiss::NoOdometry => {
                write!(f, "no Wi-Fi coarse pose: the frame has no odometry")
            }
            WifiCoarseMiss::NoScanNearby => write!(
                f,
                "no Wi-Fi coarse pose: no odometry, and no scan of a known AP within {SCAN_FALLBACK_S} s of the frame"
            ),
            WifiCoarseMiss::NoGalleryNearby => write!(
                f,
                "no Wi-Fi coarse pose: no odometry, and the scans place it more than {SNAP_RADIUS_M} m from any gallery of the pose graph"
            ),
            WifiCoarseMiss::TooFewScans { available, needed } => write!(
                f,
                "no Wi-Fi coarse pose: {available} localised scans near it, {needed} needed"
            ),
            WifiCoarseMiss::ShortBaseline { baseline_m } => write!(
                f,
                "no Wi-Fi coarse pose: the vehicle moved only {baseline_m:.1} m during the nearby scans"
            ),
        }
    }
}

/// Odometry of the query run at time `t`, interpolated between the two query frames
/// around it (no further than `max_gap_s` apart), or the nearest one within 1 s.
fn odometry_at(run: &[(f64, Pose2)], t: f64, max_gap_s: f64) -> Option<Pose2> {
    let i = run.partition_point(|(ti, _)| *ti < t);
    let after = run.get(i);
    let before = i.checked_sub(1).and_then(|j| run.get(j));
    match (before, after) {
        (Some(&(t0, p0)), Some(&(t1, p1))) if t1 - t0 <= max_gap_s && t1 > t0 => {
            let s = (t - t0) / (t1 - t0);
            let d = wrap_angle(p1.theta - p0.theta);
            Some(Pose2::new(
                p0.x + s * (p1.x - p0.x),
                p0.y + s * (p1.y - p0.y),
                wrap_angle(p0.theta + s * d),
            ))
        }
        (_, Some(&(t1, p1))) if (t1 - t).abs() <= 1.0 => Some(p1),
        (Some(&(t0, p0)), _) if (t - t0).abs() <= 1.0 => Some(p0),
        _ => None,
    }
}

/// The rigid transform `world_from_odom` that best maps `odom` points onto `world`
/// points (least squares, weights), or `None` if the points do not fix a rotation.
fn fit_rigid(pairs: &[([f64; 2], [f64; 2], f64)]) -> Option<Pose2> {
    let total: f64 = pairs.iter().map(|p| p.2).sum();
    if !total.is_finite() || total <= 0.0 {
        return None;
    }
    let mut mo = [0.0; 2];
    let mut mw = [0.0; 2];
    for (o, w, k) in pairs {
        for a in 0..2 {
            mo[a] += o[a] * k / total;
            mw[a] += w[a] * k / total;
        }
    }
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (o, w, k) in pairs {
        let (ox, oy) = (o[0] - mo[0], o[1] - mo[1]);
        let (wx, wy) = (w[0] - mw[0], w[1] - mw[1]);
        sxx += k * (ox * wx + oy * wy);
        sxy += k * (ox * wy - oy * wx);
    }
    if sxx.hypot(sxy) < 1e-9 {
        return None;
    }
    let theta = sxy.atan2(sxx);
    let rot = Pose2::new(0.0, 0.0, theta);
    let r = rot.rotate(mo);
    Some(Pose2::new(mw[0] - r[0], mw[1] - r[1], theta))
}

/// Wi-Fi coarse poses for every usable query frame of a survey, by frame id; the misses
/// say why a query has none.
pub fn query_coarse_poses(
    survey: &SurveyData,
    scene: &WifiScene,
    options: &WifiCoarseOptions,
) -> HashMap<String, Result<WifiCoarse, WifiCoarseMiss>> {
    // The query run's odometry, by time.
    let mut run: Vec<(f64, Pose2)> = survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query)
        .filter_map(|f| Some((f.time_s, f.odom?)))
        .collect();
    run.sort_by(|a, b| a.0.total_cmp(&b.0));
    let max_gap_s = 5.0;
    // Each localised scan: time, Wi-Fi position (horizontal), odometry at that time.
    // Each scan's Wi-Fi position, by time; those with odometry at their time are
    // `located` for the fits.
    let mut positions: Vec<(f64, [f64; 3])> = survey
        .scans
        .iter()
        .filter_map(|scan| {
            let l: ScanLikelihood = scene.localise(scan);
            Some((
                scan.time_s,
                l.weighted_position(scene.graph, options.top_nodes)?,
            ))
        })
        .collect();
    positions.sort_by(|a, b| a.0.total_cmp(&b.0));
    let located: Vec<(f64, [f64; 3], Pose2)> = positions
        .iter()
        .filter_map(|&(t, p)| Some((t, p, odometry_at(&run, t, max_gap_s)?)))
        .collect();
    survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query)
        .map(|f| {
            (
                f.frame_id.clone(),
                if f.odom.is_some() {
                    coarse_for(f, &located, scene.graph, options)
                } else {
                    coarse_from_scans(f, &positions, scene.graph, options)
                },
            )
        })
        .collect()
}

fn coarse_for(
    frame: &Frame,
    located: &[(f64, [f64; 3], Pose2)],
    graph: &PoseGraph,
    options: &WifiCoarseOptions,
) -> Result<WifiCoarse, WifiCoarseMiss> {
    let odom = frame.odom.ok_or(WifiCoarseMiss::NoOdometry)?;
    let near: Vec<&(f64, [f64; 3], Pose2)> = located
        .iter()
        .filter(|s| (s.0 - frame.time_s).abs() <= options.window_s)
        .collect();
    if near.len() < options.min_scans {
        return Err(WifiCoarseMiss::TooFewScans {
            available: near.len(),
            needed: options.min_scans,
        });
    }
    let baseline_m = near
        .iter()
        .flat_map(|a| {
            near.iter()
                .map(move |b| (a.2.x - b.2.x).hypot(a.2.y - b.2.y))
        })
        .fold(0.0, f64::max);
    if baseline_m < options.min_baseline_m {
        return Err(WifiCoarseMiss::ShortBaseline { baseline_m });
    }
    // Scans nearer in time weigh more: odometry drifts with distance.
    let mut pairs: Vec<Pair> = near
        .iter()
        .map(|s| {
            let dt = (s.0 - frame.time_s) / options.window_s;
            Pair {
                odom: s.2.translation(),
                wifi: [s.1[0], s.1[1]],
                z: s.1[2],
                weight: 1.0 - 0.5 * dt * dt,
            }
        })
        .collect();
    let too_few = |n: usize| WifiCoarseMiss::TooFewScans {
        available: n,
        needed: options.min_scans,
    };
    let rigid = |pairs: &[Pair]| {
        let v: Vec<([f64; 2], [f64; 2], f64)> =
            pairs.iter().map(|p| (p.odom, p.wifi, p.weight)).collect();
        fit_rigid(&v)
    };
    let mut world_from_odom = rigid(&pairs).ok_or(too_few(pairs.len()))?;
    // Trim: scans placed in another gallery or at a far node pull the fit; drop those
    // beyond three times the median residual (at least 2 m) and fit again.
    for _ in 0..2 {
        let residuals: Vec<f64> = pairs
            .iter()
            .map(|p| p.wifi_residual(&world_from_odom))
            .collect();
        let mut sorted = residuals.clone();
        sorted.sort_by(f64::total_cmp);
        let limit = (3.0 * sorted[sorted.len() / 2]).max(2.0);
        let kept: Vec<Pair> = pairs
            .iter()
            .zip(&residuals)
            .filter(|(_, r)| **r <= limit)
            .map(|(p, _)| *p)
            .collect();
        if kept.len() == pairs.len() || kept.len() < options.min_scans {
            break;
        }
        pairs = kept;
        world_from_odom = rigid(&pairs).ok_or(too_few(pairs.len()))?;
    }
    let residual_m = (pairs
        .iter()
        .map(|p| p.wifi_residual(&world_from_odom).powi(2))
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt();
    // The vehicle drives along the galleries: pull the odometry onto the graph's edges
    // (which fixes heading and traverse), the scans holding it along them.
    let snapped = snap_to_graph(world_from_odom, &pairs, graph, residual_m.max(1.0), options);
    let (world_from_odom, mut covariance) = match snapped {
        Some(s) => s,
        None => (
            world_from_odom,
            rigid_covariance(&pairs, &world_from_odom, residual_m),
        ),
    };
    // Neighbouring scans share their errors (the same APs, the same nodes, the same
    // stretch of offset from the centreline): count them as a quarter as many.
    for row in covariance.iter_mut() {
        for v in row.iter_mut() {
            *v *= CORRELATED_SCANS;
        }
    }
    let pose = (world_from_odom * odom).normalized();
    // Uncertainty of the query's pose: the fit's covariance carried to the query's
    // position, then resolved along and across its heading.
    let [ox, oy] = world_from_odom.rotate(odom.translation());
    // d pose / d (tx, ty, theta): position moves with theta by (-oy, ox).
    let j = [[1.0, 0.0, -oy], [0.0, 1.0, ox]];
    let mut pos_cov = [[0.0; 2]; 2];
    for a in 0..2 {
        for b in 0..2 {
            for k in 0..3 {
                for l in 0..3 {
                    pos_cov[a][b] += j[a][k] * covariance[k][l] * j[b][l];
                }
            }
        }
    }
    let (s, c) = pose.theta.sin_cos();
    let along = [c, s];
    let across = [-s, c];
    let var = |d: [f64; 2]| {
        (d[0] * (pos_cov[0][0] * d[0] + pos_cov[0][1] * d[1])
            + d[1] * (pos_cov[1][0] * d[0] + pos_cov[1][1] * d[1]))
            .max(0.0)
    };
    let k = options.window_sigmas;
    Ok(WifiCoarse {
        pose,
        scans_used: pairs.len(),
        residual_m,
        axial_m: (k * var(along).sqrt()).clamp(options.min_axial_m, options.max_axial_m),
        traverse_m: (k * var(across).sqrt()).clamp(options.min_traverse_m, options.max_traverse_m),
        rot_rad: (k * covariance[2][2].max(0.0).sqrt())
            .clamp(options.min_rot_rad, options.max_rot_rad),
        either_direction: false,
    })
}

/// Scans within this many seconds of a query without odometry give its position.
pub const SCAN_FALLBACK_S: f64 = 3.0;

/// How far a vehicle's heading strays from its gallery's direction (one sigma,
/// radians): the fallback's heading uncertainty.
const GALLERY_HEADING_SIGMA_RAD: f64 = 0.05;

/// A single scan's position error (one sigma, metres) where the scans near a query do
/// not scatter more: a floor on the fallback's position uncertainty.
const SCAN_POSITION_SIGMA_M: f64 = 1.0;

/// The coarse pose of a query without odometry: the scans heard within
/// [`SCAN_FALLBACK_S`] of it, nearer ones weighing more, averaged; that position moved
/// onto the nearest edge of the pose graph on its level, with the edge's direction as
/// the heading (either way along it); the window from the scans' scatter along the
/// edge (at least [`SCAN_POSITION_SIGMA_M`]), the gallery's width across, and
/// [`GALLERY_HEADING_SIGMA_RAD`] in heading.
fn coarse_from_scans(
    frame: &Frame,
    positions: &[(f64, [f64; 3])],
    graph: &PoseGraph,
    options: &WifiCoarseOptions,
) -> Result<WifiCoarse, WifiCoarseMiss> {
    let near: Vec<(f64, [f64; 3])> = positions
        .iter()
        .filter(|(t, _)| (t - frame.time_s).abs() <= SCAN_FALLBACK_S)
        .map(|&(t, p)| (1.0 / (1.0 + (t - frame.time_s).abs()), p))
        .collect();
    let total: f64 = near.iter().map(|n| n.0).sum();
    if near.is_empty() || total <= 0.0 {
        return Err(WifiCoarseMiss::NoScanNearby);
    }
    let mut mean = [0.0; 3];
    for (w, p) in &near {
        for (m, v) in mean.iter_mut().zip(p) {
            *m += w * v / total;
        }
    }
    let (q, _, heading) =
        closest_edge(graph, [mean[0], mean[1]], mean[2]).ok_or(WifiCoarseMiss::NoGalleryNearby)?;
    let (s, c) = heading.sin_cos();
    let along = |p: &[f64; 3]| (p[0] - q[0]) * c + (p[1] - q[1]) * s;
    let scatter = (near.iter().map(|(w, p)| w * along(p).powi(2)).sum::<f64>() / total).sqrt();
    let k = options.window_sigmas;
    Ok(WifiCoarse {
        pose: Pose2::new(q[0], q[1], heading),
        scans_used: near.len(),
        residual_m: scatter,
        axial_m: (k * scatter.max(SCAN_POSITION_SIGMA_M))
            .clamp(options.min_axial_m, options.max_axial_m),
        traverse_m: (k * CENTRELINE_SIGMA_M).clamp(options.min_traverse_m, options.max_traverse_m),
        rot_rad: (k * GALLERY_HEADING_SIGMA_RAD).clamp(options.min_rot_rad, options.max_rot_rad),
        either_direction: true,
    })
}

/// A scan in a query's fit: odometry there, its Wi-Fi position, weight.
#[derive(Clone, Copy, Debug)]
struct Pair {
    odom: [f64; 2],
    wifi: [f64; 2],
    z: f64,
    weight: f64,
}

impl Pair {
    fn wifi_residual(&self, world_from_odom: &Pose2) -> f64 {
        let p = world_from_odom.transform(self.odom);
        (p[0] - self.wifi[0]).hypot(p[1] - self.wifi[1])
    }
}

/// Scans per independent one, for the fit's covariance.
const CORRELATED_SCANS: f64 = 4.0;
/// How far (m) the vehicle is taken to stray from a gallery's centreline.
const CENTRELINE_SIGMA_M: f64 = 0.5;
/// Points further than this from every edge are not pulled onto one.
const SNAP_RADIUS_M: f64 = 4.0;
/// Edges this far above or below a scan's Wi-Fi height are on another level.
const LEVEL_TOLERANCE_M: f64 = 3.0;

/// The closest point to `p` on the graph's edges near height `z`, if within reach.
fn closest_on_graph(graph: &PoseGraph, p: [f64; 2], z: f64) -> Option<([f64; 2], f64)> {
    closest_edge(graph, p, z).map(|(q, dist, _)| (q, dist))
}

/// The closest point of the graph's edges on `z`'s level to `p` within
/// [`SNAP_RADIUS_M`], its distance, and the edge's direction there (radians).
fn closest_edge(graph: &PoseGraph, p: [f64; 2], z: f64) -> Option<([f64; 2], f64, f64)> {
    let mut best: Option<([f64; 2], f64, f64)> = None;
    for &(i, j) in &graph.edges {
        let (Some(a), Some(b)) = (graph.nodes.get(i), graph.nodes.get(j)) else {
            continue;
        };
        if (a.position[2] - z).abs() > LEVEL_TOLERANCE_M
            && (b.position[2] - z).abs() > LEVEL_TOLERANCE_M
        {
            continue;
        }
        let (a, b) = (
            [a.position[0], a.position[1]],
            [b.position[0], b.position[1]],
        );
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * d[0], a[1] + t * d[1]];
        let dist = (p[0] - q[0]).hypot(p[1] - q[1]);
        if dist <= SNAP_RADIUS_M && best.is_none_or(|(_, bd, _)| dist < bd) {
            best = Some((q, dist, d[1].atan2(d[0])));
        }
    }
    best
}

type Cov3 = [[f64; 3]; 3];

fn invert3(m: &Cov3) -> Option<Cov3> {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if !det.is_finite() || det.abs() <= 1e-300 {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (r, row) in inv.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            let (r1, r2) = ((c + 1) % 3, (c + 2) % 3);
            let (c1, c2) = ((r + 1) % 3, (r + 2) % 3);
            *v = (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]) / det;
        }
    }
    Some(inv)
}

/// Covariance of the rigid fit alone (scans only), for when the graph cannot help.
fn rigid_covariance(pairs: &[Pair], world_from_odom: &Pose2, sigma_m: f64) -> Cov3 {
    let mut h = [[0.0; 3]; 3];
    let w = 1.0 / (sigma_m.max(0.5) * sigma_m.max(0.5));
    for p in pairs {
        let [rx, ry] = world_from_odom.rotate(p.odom);
        for row in [[1.0, 0.0, -ry], [0.0, 1.0, rx]] {
            accumulate(&mut h, &mut [0.0; 3], row, 0.0, w * p.weight);
        }
    }
    invert3(&h).unwrap_or([[1e6, 0.0, 0.0], [0.0, 1e6, 0.0], [0.0, 0.0, 1.0]])
}

fn accumulate(h: &mut Cov3, g: &mut [f64; 3], row: [f64; 3], residual: f64, weight: f64) {
    for a in 0..3 {
        g[a] += weight * row[a] * residual;
        for b in 0..3 {
            h[a][b] += weight * row[a] * row[b];
        }
    }
}

/// Gauss–Newton on `world_from_odom`: the scans' positions (sigma `wifi_sigma_m`) and
/// every scan's odometry point onto its nearest graph edge (point to line, sigma
/// [`CENTRELINE_SIGMA_M`]). Returns the fit and its covariance, or `None` when too
/// few points lie near an edge for the graph to say anything.
fn snap_to_graph(
    start: Pose2,
    pairs: &[Pair],
    graph: &PoseGraph,
    wifi_sigma_m: f64,
    options: &WifiCoarseOptions,
) -> Option<(Pose2, Cov3)> {
    let mut x = start;
    let w_wifi = 1.0 / (wifi_sigma_m * wifi_sigma_m);
    let w_line = 1.0 / (CENTRELINE_SIGMA_M * CENTRELINE_SIGMA_M);
    let mut last_h = None;
    for _ in 0..10 {
        let mut h = [[0.0; 3]; 3];
        let mut g = [0.0; 3];
        let mut snapped = 0;
        for p in pairs {
            let [rx, ry] = x.rotate(p.odom);
            let world = [x.x + rx, x.y + ry];
            let jx = [1.0, 0.0, -ry];
            let jy = [0.0, 1.0, rx];
            accumulate(&mut h, &mut g, jx, world[0] - p.wifi[0], w_wifi * p.weight);
            accumulate(&mut h, &mut g, jy, world[1] - p.wifi[1], w_wifi * p.weight);
            if let Some((q, dist)) = closest_on_graph(graph, world, p.z) {
                // A point exactly on its edge adds no residual (and has no direction).
                if dist > 1e-9 {
                    let n = [(world[0] - q[0]) / dist, (world[1] - q[1]) / dist];
                    let row = [n[0], n[1], n[0] * jx[2] + n[1] * jy[2]];
                    accumulate(&mut h, &mut g, row, dist, w_line * p.weight);
                }
                snapped += 1;
            }
        }
        if snapped < options.min_scans {
            return None;
        }
        let inv = invert3(&h)?;
        let step: Vec<f64> = (0..3)
            .map(|a| -(inv[a][0] * g[0] + inv[a][1] * g[1] + inv[a][2] * g[2]))
            .collect();
        x = Pose2::new(x.x + step[0], x.y + step[1], wrap_angle(x.theta + step[2]));
        last_h = Some(inv);
        if step[0].hypot(step[1]) < 1e-4 && step[2].abs() < 1e-6 {
            break;
        }
    }
    let cov = last_h?;
    x.is_finite().then_some((x, cov))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rigid_fit_recovers_a_known_transform() {
        let truth = Pose2::new(10.0, -4.0, 0.7);
        let pairs: Vec<_> = (0..10)
            .map(|k| {
                let o = [k as f64 * 3.0, (k as f64 * 0.7).sin()];
                (o, truth.transform(o), 1.0)
            })
            .collect();
        let fit = fit_rigid(&pairs).expect("fit");
        assert!((fit.x - truth.x).abs() < 1e-9);
        assert!((fit.y - truth.y).abs() < 1e-9);
        assert!((fit.theta - truth.theta).abs() < 1e-9);
        // One point fixes no rotation.
        assert!(fit_rigid(&pairs[..1]).is_none());
    }

    #[test]
    fn odometry_is_interpolated_between_frames_only_over_short_gaps() {
        let run = vec![
            (0.0, Pose2::new(0.0, 0.0, 3.1)),
            (2.0, Pose2::new(2.0, 0.0, -3.1)),
            (20.0, Pose2::new(20.0, 0.0, 0.0)),
        ];
        let p = odometry_at(&run, 1.0, 5.0).expect("between");
        assert!((p.x - 1.0).abs() < 1e-12);
        // Interpolated across ±pi, not through zero.
        assert!(p.theta.abs() > 3.0, "{}", p.theta);
        assert!(odometry_at(&run, 10.0, 5.0).is_none());
        assert!(odometry_at(&run, 20.5, 5.0).is_some());
    }
}
