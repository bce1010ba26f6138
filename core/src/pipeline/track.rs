//! Queries of a run without odometry, placed again from the queries beside them in
//! time. Without odometry a query's coarse pose is where the scans of a few seconds
//! put it, and those share one place's shadowing: some are metres off, beyond any
//! window the refinement can search. A vehicle drives on at about the speed it had,
//! so a query between two placed ones lies near the line between them, and one after
//! two placed ones near where they lead; each pass refines the unplaced queries beside
//! placed ones from that prediction, until a pass places none.

use super::queries::{QueryResult, refine_frame};
use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::params::{Params, RefineParams};
use crate::refine::{RefineMap, sigma_window};
use crate::survey::{CoarseSigma, Frame, Survey};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// A placed query further than this in time from the one predicted is not used, s.
pub const TRACK_GAP_S: f64 = 3.0;

/// Passes over the unplaced queries at most: each reaches one query further from the
/// placed ones.
const TRACK_PASSES: usize = 12;

/// The prediction's sigmas (along the motion m, across m, heading rad) grow with the
/// time to the nearest placed query, faster where it is extrapolated than between two:
/// a vehicle's speed changes by a few tenths of a metre a second over a second, its
/// heading by a few degrees where a gallery bends.
const BASE_SIGMA: [f64; 3] = [0.05, 0.03, 0.005];
const SIGMA_PER_S_BETWEEN: [f64; 3] = [0.25, 0.05, 0.03];
const SIGMA_PER_S_BEYOND: [f64; 3] = [0.5, 0.1, 0.05];

/// The fastest a vehicle drives, m/s: two placed queries that imply more are not a
/// track.
const MAX_SPEED_M_S: f64 = 8.0;

/// A placed query: its time and pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placed {
    pub time_s: f64,
    pub pose: Pose2,
}

/// Where a query at `time_s` is, from the placed queries of its run and level
/// (`placed`, any order): between the nearest placed before and after it where both
/// are within [`TRACK_GAP_S`], else on from the two nearest before it (or back from
/// the two nearest after it); with the prediction's sigmas. `None` where no placed
/// query is near enough in time.
pub fn predict(placed: &[Placed], time_s: f64) -> Option<(Pose2, CoarseSigma)> {
    let before = |gap: f64| {
        placed
            .iter()
            .filter(move |p| p.time_s < time_s && time_s - p.time_s <= gap)
    };
    let after = |gap: f64| {
        placed
            .iter()
            .filter(move |p| p.time_s > time_s && p.time_s - time_s <= gap)
    };
    let latest = |it: &mut dyn Iterator<Item = &Placed>| {
        it.max_by(|a, b| a.time_s.total_cmp(&b.time_s)).copied()
    };
    let earliest = |it: &mut dyn Iterator<Item = &Placed>| {
        it.min_by(|a, b| a.time_s.total_cmp(&b.time_s)).copied()
    };
    let b = latest(&mut before(TRACK_GAP_S));
    let c = earliest(&mut after(TRACK_GAP_S));
    let sigma = |dt: f64, per_s: [f64; 3]| CoarseSigma {
        axial_m: BASE_SIGMA[0] + per_s[0] * dt,
        traverse_m: BASE_SIGMA[1] + per_s[1] * dt,
        theta_rad: BASE_SIGMA[2] + per_s[2] * dt,
    };
    if let (Some(b), Some(c)) = (b, c) {
        let span = c.time_s - b.time_s;
        if speed(&b, &c) <= MAX_SPEED_M_S && span > 0.0 {
            let f = (time_s - b.time_s) / span;
            let dt = (time_s - b.time_s).min(c.time_s - time_s);
            return Some((between(&b.pose, &c.pose, f), sigma(dt, SIGMA_PER_S_BETWEEN)));
        }
    }
    // On from the two before it, or back from the two after it.
    let on = b.and_then(|b| {
        let a = latest(&mut before(TRACK_GAP_S).filter(|p| p.time_s < b.time_s))?;
        Some((a, b))
    });
    let back = c.and_then(|c| {
        let d = earliest(&mut after(TRACK_GAP_S).filter(|p| p.time_s > c.time_s))?;
        Some((d, c))
    });
    for (far, near) in [on, back].into_iter().flatten() {
        let span = near.time_s - far.time_s;
        if span.abs() < 1e-6 || speed(&far, &near) > MAX_SPEED_M_S {
            continue;
        }
        let f = (time_s - far.time_s) / span;
        let dt = (time_s - near.time_s).abs();
        return Some((
            between(&far.pose, &near.pose, f),
            sigma(dt, SIGMA_PER_S_BEYOND),
        ));
    }
    None
}

/// Refines again, pass after pass, each of `frames` (queries without odometry) whose
/// result is not applied, from where the applied queries beside it in time put it
/// ([`predict`]), over the window of that prediction's sigmas; a fit the gate applies
/// replaces the result, which keeps its coarse pose and says where the search started
/// (`tracked`). Stops when a pass applies none. First, an applied fit outside the
/// window the others predict for it is taken back: a place that looks alike, which
/// the scans' wide window held too.
pub(super) fn follow_the_track(
    survey: &Survey,
    map: &RefineMap,
    params: &Params,
    frames: &[&Frame],
    results: &mut [QueryResult],
    cancel: &AtomicBool,
) {
    // Each frame's result, by its id.
    let index: HashMap<&str, usize> = results
        .iter()
        .enumerate()
        .map(|(k, r)| (r.frame_id.as_str(), k))
        .collect();
    let frames: Vec<(usize, &Frame)> = frames
        .iter()
        .filter_map(|f| Some((*index.get(f.frame_id.as_str())?, *f)))
        .collect();
    let time_of: HashMap<&str, f64> = survey
        .frames
        .iter()
        .map(|f| (f.frame_id.as_str(), f.time_s))
        .collect();
    // The applied results by level. A query's own result never enters its prediction:
    // `predict` reads only placed queries before or after its time.
    let placed_of = |results: &[QueryResult]| {
        let mut placed: HashMap<Option<String>, Vec<Placed>> = HashMap::new();
        for r in results.iter().filter(|r| r.applied) {
            if let Some(&time_s) = time_of.get(r.frame_id.as_str()) {
                placed.entry(r.level.clone()).or_default().push(Placed {
                    time_s,
                    pose: r.final_pose,
                });
            }
        }
        placed
    };
    let placed = placed_of(results);
    let outliers: Vec<(usize, String)> = frames
        .iter()
        .filter(|(k, _)| results.get(*k).is_some_and(|r| r.applied))
        .filter_map(|&(k, f)| {
            let (predicted, sigma) = predict(placed.get(&f.level)?, f.time_s)?;
            let window = sigma_window(&params.refine, &sigma);
            let fit = results.get(k)?.final_pose;
            beyond_window(&fit, &predicted, &window).then(|| {
                (
                    k,
                    format!(
                        "{:.2} m from where the queries beside it in time put it, outside their window",
                        fit.distance(&predicted)
                    ),
                )
            })
        })
        .collect();
    for (k, reason) in outliers {
        if let Some(r) = results.get_mut(k) {
            r.applied = false;
            r.final_pose = r.coarse;
            r.reason = Some(reason);
        }
    }
    for _ in 0..TRACK_PASSES {
        if cancel.load(Ordering::Relaxed) {
            return;
        }
        let placed = placed_of(results);
        let open: Vec<(usize, &Frame, Pose2, RefineParams)> = frames
            .iter()
            .filter(|(k, _)| results.get(*k).is_some_and(|r| !r.applied))
            .filter_map(|&(k, f)| {
                let (pose, sigma) = predict(placed.get(&f.level)?, f.time_s)?;
                Some((k, f, pose, sigma_window(&params.refine, &sigma)))
            })
            .collect();
        let found: Vec<(usize, QueryResult)> = open
            .par_iter()
            .filter_map(|(k, f, predicted, window)| {
                let previous = results.get(*k)?;
                let start = Instant::now();
                let r = refine_frame(survey, map, f, *predicted, window, &params.mosaic).ok()?;
                r.applied.then(|| {
                    (
                        *k,
                        QueryResult {
                            frame_id: f.frame_id.clone(),
                            level: f.level.clone(),
                            coarse: previous.coarse,
                            coarse_source: previous.coarse_source.clone(),
                            refined: r.refined,
                            final_pose: r.final_pose,
                            applied: true,
                            score: r.score.is_finite().then_some(r.score),
                            confidence: r.confidence,
                            gt: f.gt,
                            window: [window.axial_m, window.traverse_m, window.rot_rad],
                            time_ms: start.elapsed().as_secs_f64() * 1e3,
                            fit: r.features,
                            second_look: r.second_look,
                            reason: None,
                            tracked: Some(*predicted),
                        },
                    )
                })
            })
            .collect();
        if found.is_empty() {
            return;
        }
        for (k, r) in found {
            if let Some(slot) = results.get_mut(k) {
                *slot = r;
            }
        }
    }
}

/// Whether `fit` lies outside the search window `window` around `predicted` (along and
/// across the predicted heading, and in heading).
pub fn beyond_window(fit: &Pose2, predicted: &Pose2, window: &RefineParams) -> bool {
    let (s, c) = predicted.theta.sin_cos();
    let (dx, dy) = (fit.x - predicted.x, fit.y - predicted.y);
    let (along, across) = (c * dx + s * dy, -s * dx + c * dy);
    let turned = angle_diff(fit.theta, predicted.theta);
    along.abs() > window.axial_m
        || across.abs() > window.traverse_m
        || turned.abs() > window.rot_rad
}

fn speed(a: &Placed, b: &Placed) -> f64 {
    a.pose.distance(&b.pose) / (b.time_s - a.time_s).abs().max(1e-6)
}

/// The pose a fraction `f` of the way from `a` to `b` (beyond `b` where `f > 1`,
/// before `a` where `f < 0`): position and heading linear in `f`.
fn between(a: &Pose2, b: &Pose2, f: f64) -> Pose2 {
    Pose2::new(
        a.x + f * (b.x - a.x),
        a.y + f * (b.y - a.y),
        wrap_angle(a.theta + f * angle_diff(b.theta, a.theta)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vehicle at 2 m/s along x, turning 0.05 rad a second.
    fn drive(t: f64) -> Placed {
        Placed {
            time_s: t,
            pose: Pose2::new(2.0 * t, 0.1, 0.05 * t),
        }
    }

    #[test]
    fn a_query_between_two_placed_ones_lies_between_them() {
        let placed = [drive(0.0), drive(1.0), drive(3.0)];
        let (pose, sigma) = predict(&placed, 2.0).unwrap();
        assert!(pose.distance(&drive(2.0).pose) < 1e-9, "{pose:?}");
        assert!((pose.theta - 0.1).abs() < 1e-9);
        // One second from either: 5 + 25 cm along.
        assert!((sigma.axial_m - 0.30).abs() < 1e-9, "{sigma:?}");
    }

    #[test]
    fn a_query_after_two_placed_ones_is_where_they_lead_and_less_sure() {
        let placed = [drive(0.0), drive(0.5)];
        let (pose, sigma) = predict(&placed, 1.5).unwrap();
        assert!(pose.distance(&drive(1.5).pose) < 1e-9, "{pose:?}");
        assert!((sigma.axial_m - 0.55).abs() < 1e-9, "{sigma:?}");
        // And before two placed ones, back along the way they came.
        let (pose, _) = predict(&[drive(2.0), drive(2.5)], 1.0).unwrap();
        assert!(pose.distance(&drive(1.0).pose) < 1e-9);
        // The heading wraps through ±π.
        let turned = [
            Placed {
                time_s: 0.0,
                pose: Pose2::new(0.0, 0.0, 3.1),
            },
            Placed {
                time_s: 1.0,
                pose: Pose2::new(1.0, 0.0, -3.1),
            },
        ];
        let (pose, _) = predict(&turned, 0.5).unwrap();
        assert!(
            angle_diff(pose.theta, std::f64::consts::PI).abs() < 1e-9,
            "{pose:?}"
        );
    }

    #[test]
    fn a_fit_is_beyond_the_window_along_across_or_turned() {
        let window = RefineParams {
            axial_m: 0.5,
            traverse_m: 0.2,
            rot_rad: 0.1,
            ..RefineParams::default()
        };
        // Heading along y: "along" is y.
        let predicted = Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let at = |x: f64, y: f64, t: f64| Pose2::new(1.0 + x, 2.0 + y, predicted.theta + t);
        assert!(!beyond_window(&at(0.15, 0.45, 0.05), &predicted, &window));
        assert!(beyond_window(&at(0.0, 0.55, 0.0), &predicted, &window));
        assert!(beyond_window(&at(0.25, 0.0, 0.0), &predicted, &window));
        assert!(beyond_window(&at(0.0, 0.0, -0.15), &predicted, &window));
    }

    #[test]
    fn nothing_is_predicted_from_too_far_or_from_an_impossible_track() {
        assert!(predict(&[drive(0.0), drive(0.5)], 0.5 + TRACK_GAP_S + 0.1).is_none());
        assert!(predict(&[drive(0.0)], 1.0).is_none());
        // 20 m in a second is no vehicle.
        let jump = [
            drive(0.0),
            Placed {
                time_s: 1.0,
                pose: Pose2::new(20.0, 0.0, 0.0),
            },
        ];
        assert!(predict(&jump, 0.5).is_none());
        assert!(predict(&jump, 1.5).is_none());
    }
}
