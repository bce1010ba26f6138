//! Reference poses from odometry and anchors (spec §4.2): a planar least-squares problem
//! with one relative-pose residual per consecutive odometry pair and one prior per
//! anchor (heading-free anchors constrain position only), solved by Gauss–Newton with a
//! sparse Cholesky factorisation. No anchor leaves odometry as it is; one gives a rigid
//! alignment.

use crate::error::Warning;
use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::survey::{Anchor, Frame, Role, SkippedFrame};
use nalgebra::DVector;
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
use std::collections::HashMap;

/// How the reference poses were obtained.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Alignment {
    /// No anchors: odometry as it is.
    Odometry,
    /// One anchor (or only one usable): odometry moved rigidly onto it.
    Rigid,
    /// Several anchors: the least-squares adjustment.
    LeastSquares {
        iterations: usize,
        rms_anchor_residual_m: f64,
    },
}

/// Noise model of the adjustment (standard deviations).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdjustmentNoise {
    /// Odometry translation: `base + per_metre * distance`, metres.
    pub odom_translation: (f64, f64),
    /// Odometry rotation: `base + per_metre * distance`, radians.
    pub odom_rotation: (f64, f64),
    pub anchor_position_m: f64,
    pub anchor_heading_rad: f64,
}

impl Default for AdjustmentNoise {
    fn default() -> Self {
        Self {
            odom_translation: (0.002, 0.01),
            odom_rotation: (0.0005, 0.001),
            anchor_position_m: 0.005,
            anchor_heading_rad: 0.003,
        }
    }
}

/// The world pose of every reference frame's vehicle.
#[derive(Clone, Debug)]
pub struct ReferencePoses {
    /// `world_from_vehicle` per frame of the survey (`None` for queries and frames
    /// without a pose).
    pub world_from_vehicle: Vec<Option<Pose2>>,
    pub alignment: Alignment,
    pub anchors_used: usize,
    /// Reference frames with neither odometry nor an anchor with heading.
    pub skipped: Vec<SkippedFrame>,
    pub warnings: Vec<Warning>,
}

struct State {
    odom: Pose2,
    frames: Vec<usize>,
}

/// Solves the reference poses of `frames` given `anchors`.
pub fn solve_reference_poses(
    frames: &[Frame],
    anchors: &[Anchor],
    noise: &AdjustmentNoise,
) -> ReferencePoses {
    let mut result = ReferencePoses {
        world_from_vehicle: vec![None; frames.len()],
        alignment: Alignment::Odometry,
        anchors_used: 0,
        skipped: Vec::new(),
        warnings: Vec::new(),
    };
    let anchor_of: HashMap<&str, &Anchor> =
        anchors.iter().map(|a| (a.frame_id.as_str(), a)).collect();

    // Vehicle states: reference frames with odometry, one state per distinct
    // (time, odometry) so that several cameras at one instant share a pose.
    let mut order: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].role == Role::Reference)
        .collect();
    order.sort_by(|&a, &b| frames[a].time_s.total_cmp(&frames[b].time_s));
    let mut states: Vec<State> = Vec::new();
    let mut state_key: HashMap<(u64, u64, u64, u64), usize> = HashMap::new();
    for &i in &order {
        let f = &frames[i];
        match f.odom {
            Some(odom) => {
                let key = (
                    f.time_s.to_bits(),
                    odom.x.to_bits(),
                    odom.y.to_bits(),
                    odom.theta.to_bits(),
                );
                let s = *state_key.entry(key).or_insert_with(|| {
                    states.push(State {
                        odom,
                        frames: Vec::new(),
                    });
                    states.len() - 1
                });
                states[s].frames.push(i);
            }
            None => match anchor_of.get(f.frame_id.as_str()).map(|a| a.pose) {
                Some(crate::survey::AnchorPose {
                    x,
                    y,
                    theta: Some(theta),
                }) => {
                    result.world_from_vehicle[i] = Some(Pose2::new(x, y, theta));
                    result.anchors_used += 1;
                }
                _ => result.skipped.push(SkippedFrame {
                    frame_id: f.frame_id.clone(),
                    reason: "no odometry and no anchor with a heading".into(),
                }),
            },
        }
    }

    // Anchors on states.
    let mut priors: Vec<(usize, [f64; 2], Option<f64>)> = Vec::new();
    for (s, state) in states.iter().enumerate() {
        if let Some(a) = state
            .frames
            .iter()
            .find_map(|&i| anchor_of.get(frames[i].frame_id.as_str()))
        {
            priors.push((s, [a.pose.x, a.pose.y], a.pose.theta));
        }
    }
    result.anchors_used += priors.len();

    let odom: Vec<Pose2> = states.iter().map(|s| s.odom).collect();
    let mut poses = rigid_alignment(&odom, &priors)
        .map(|t| odom.iter().map(|o| t * *o).collect())
        .unwrap_or_else(|| odom.clone());
    if priors.len() >= 2 {
        piecewise_initial_guess(&odom, &priors, &mut poses);
    }
    result.alignment = match priors.len() {
        0 => Alignment::Odometry,
        1 => Alignment::Rigid,
        _ => match adjust(&odom, &priors, noise, &mut poses) {
            Ok(alignment) => alignment,
            Err(message) => {
                result.warnings.push(Warning {
                    location: "anchors".into(),
                    message: format!("{message}; using the rigid alignment"),
                });
                Alignment::Rigid
            }
        },
    };
    for (state, pose) in states.iter().zip(&poses) {
        for &i in &state.frames {
            result.world_from_vehicle[i] = Some(pose.normalized());
        }
    }
    result
}

/// The rigid transform `world_from_odom` that best puts the anchored states on their
/// anchors: through the first anchor with a heading, or by a 2-D Procrustes fit of
/// positions, or a translation for a lone heading-free anchor.
fn rigid_alignment(odom: &[Pose2], priors: &[(usize, [f64; 2], Option<f64>)]) -> Option<Pose2> {
    if let Some(&(s, p, Some(theta))) = priors.iter().find(|p| p.2.is_some()) {
        return Some(Pose2::new(p[0], p[1], theta) * odom[s].inverse());
    }
    match priors {
        [] => None,
        [(s, p, _)] => Some(Pose2::new(p[0] - odom[*s].x, p[1] - odom[*s].y, 0.0)),
        _ => {
            let n = priors.len() as f64;
            let (mut ca, mut cb) = ([0.0; 2], [0.0; 2]);
            for &(s, p, _) in priors {
                ca = [ca[0] + odom[s].x / n, ca[1] + odom[s].y / n];
                cb = [cb[0] + p[0] / n, cb[1] + p[1] / n];
            }
            let (mut sxx, mut sxy) = (0.0, 0.0);
            for &(s, p, _) in priors {
                let a = [odom[s].x - ca[0], odom[s].y - ca[1]];
                let b = [p[0] - cb[0], p[1] - cb[1]];
                sxx += a[0] * b[0] + a[1] * b[1];
                sxy += a[0] * b[1] - a[1] * b[0];
            }
            let theta = sxy.atan2(sxx);
            let rotated = Pose2::new(0.0, 0.0, theta).transform(ca);
            Some(Pose2::new(cb[0] - rotated[0], cb[1] - rotated[1], theta))
        }
    }
}

/// A starting point close to the solution even after long drift: each stretch of
/// odometry between consecutive anchors is turned and moved so that its chord runs
/// from one anchor to the next; the stretches before the first and after the last
/// anchor follow their neighbour.
fn piecewise_initial_guess(
    odom: &[Pose2],
    priors: &[(usize, [f64; 2], Option<f64>)],
    poses: &mut [Pose2],
) {
    let mut sorted: Vec<(usize, [f64; 2])> = priors.iter().map(|&(s, p, _)| (s, p)).collect();
    sorted.sort_by_key(|&(s, _)| s);
    sorted.dedup_by_key(|&mut (s, _)| s);
    if sorted.len() < 2 {
        return;
    }
    let transform_for = |k: usize| -> Pose2 {
        let ((sa, pa), (sb, pb)) = (sorted[k], sorted[k + 1]);
        let (oa, ob) = (odom[sa], odom[sb]);
        let chord_odom = (ob.y - oa.y).atan2(ob.x - oa.x);
        let chord_world = (pb[1] - pa[1]).atan2(pb[0] - pa[0]);
        let short =
            (ob.x - oa.x).hypot(ob.y - oa.y) < 1e-6 || (pb[0] - pa[0]).hypot(pb[1] - pa[1]) < 1e-6;
        let phi = if short {
            0.0
        } else {
            wrap_angle(chord_world - chord_odom)
        };
        // world_from_odom: rotate by phi about oa, then move oa onto pa.
        let rotated = Pose2::new(0.0, 0.0, phi).transform([oa.x, oa.y]);
        Pose2::new(pa[0] - rotated[0], pa[1] - rotated[1], phi)
    };
    let segments = sorted.len() - 1;
    for (i, pose) in poses.iter_mut().enumerate() {
        let k = sorted
            .partition_point(|&(s, _)| s <= i)
            .saturating_sub(1)
            .min(segments - 1);
        *pose = transform_for(k) * odom[i];
    }
}

#[allow(clippy::needless_range_loop)] // 3×3 block algebra reads best with indices
fn adjust(
    odom: &[Pose2],
    priors: &[(usize, [f64; 2], Option<f64>)],
    noise: &AdjustmentNoise,
    poses: &mut [Pose2],
) -> Result<Alignment, String> {
    let n = poses.len();
    let measurements: Vec<Pose2> = odom.windows(2).map(|w| w[0].between(&w[1])).collect();
    let mut iterations = 0;
    for _ in 0..30 {
        iterations += 1;
        let mut coo = CooMatrix::new(3 * n, 3 * n);
        let mut g = DVector::<f64>::zeros(3 * n);
        // Odometry factors.
        for (k, z) in measurements.iter().enumerate() {
            let (a, b) = (poses[k], poses[k + 1]);
            let (s, c) = a.theta.sin_cos();
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let e = [
                c * dx + s * dy - z.x,
                -s * dx + c * dy - z.y,
                angle_diff(b.theta - a.theta, z.theta),
            ];
            let d = z.x.hypot(z.y);
            let st = noise.odom_translation.0 + noise.odom_translation.1 * d;
            let sr = noise.odom_rotation.0 + noise.odom_rotation.1 * d;
            let w = [1.0 / (st * st), 1.0 / (st * st), 1.0 / (sr * sr)];
            // Jacobians w.r.t. (xa, ya, tha) and (xb, yb, thb).
            let ja = [
                [-c, -s, -s * dx + c * dy],
                [s, -c, -c * dx - s * dy],
                [0.0, 0.0, -1.0],
            ];
            let jb = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
            let blocks = [(3 * k, &ja), (3 * (k + 1), &jb)];
            for &(ri, ji) in &blocks {
                for p in 0..3 {
                    let mut grad = 0.0;
                    for r in 0..3 {
                        grad += ji[r][p] * w[r] * e[r];
                    }
                    g[ri + p] += grad;
                    for &(rj, jj) in &blocks {
                        for q in 0..3 {
                            let mut h = 0.0;
                            for r in 0..3 {
                                h += ji[r][p] * w[r] * jj[r][q];
                            }
                            if h != 0.0 {
                                coo.push(ri + p, rj + q, h);
                            }
                        }
                    }
                }
            }
        }
        // Anchor priors.
        let wp = 1.0 / noise.anchor_position_m.powi(2);
        let wh = 1.0 / noise.anchor_heading_rad.powi(2);
        for &(s, p, theta) in priors {
            let pose = poses[s];
            g[3 * s] += wp * (pose.x - p[0]);
            g[3 * s + 1] += wp * (pose.y - p[1]);
            coo.push(3 * s, 3 * s, wp);
            coo.push(3 * s + 1, 3 * s + 1, wp);
            if let Some(t) = theta {
                g[3 * s + 2] += wh * angle_diff(pose.theta, t);
                coo.push(3 * s + 2, 3 * s + 2, wh);
            }
        }
        // A whisper of damping keeps gauge-free directions (collinear heading-free
        // anchors) solvable without moving anything measurable.
        for i in 0..3 * n {
            coo.push(i, i, 1e-6);
        }
        let h = CscMatrix::from(&coo);
        let chol = CscCholesky::factor(&h)
            .map_err(|e| format!("the anchor adjustment is singular ({e:?})"))?;
        let step = chol.solve(&(-g));
        let mut largest: f64 = 0.0;
        for (i, pose) in poses.iter_mut().enumerate() {
            pose.x += step[3 * i];
            pose.y += step[3 * i + 1];
            pose.theta = wrap_angle(pose.theta + step[3 * i + 2]);
            largest = largest
                .max(step[3 * i].abs())
                .max(step[3 * i + 1].abs())
                .max(step[3 * i + 2].abs());
        }
        if !largest.is_finite() {
            return Err("the anchor adjustment diverged".into());
        }
        if largest < 1e-7 {
            break;
        }
    }
    let rms = (priors
        .iter()
        .map(|&(s, p, _)| (poses[s].x - p[0]).powi(2) + (poses[s].y - p[1]).powi(2))
        .sum::<f64>()
        / priors.len() as f64)
        .sqrt();
    Ok(Alignment::LeastSquares {
        iterations,
        rms_anchor_residual_m: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::survey::AnchorPose;

    fn frame(i: usize, odom: Pose2) -> Frame {
        Frame::odometry_only(format!("f{i}"), i as f64, odom)
    }

    /// A curved true path, and odometry with a scale error and a heading bias.
    fn drifting(n: usize) -> (Vec<Pose2>, Vec<Frame>) {
        let mut truth = vec![Pose2::new(5.0, -2.0, 0.3)];
        let mut odom = vec![Pose2::IDENTITY];
        for k in 1..n {
            let step = Pose2::new(0.5, 0.0, 0.01 * ((k as f64) / 10.0).sin());
            truth.push(truth[k - 1] * step);
            let measured = Pose2::new(0.5 * 1.02, 0.0, step.theta + 0.0002);
            odom.push(odom[k - 1] * measured);
        }
        let frames = odom.iter().enumerate().map(|(i, o)| frame(i, *o)).collect();
        (truth, frames)
    }

    fn anchor(frames: &[Frame], truth: &[Pose2], i: usize, heading: bool) -> Anchor {
        Anchor {
            frame_id: frames[i].frame_id.clone(),
            pose: AnchorPose {
                x: truth[i].x,
                y: truth[i].y,
                theta: heading.then_some(truth[i].theta),
            },
        }
    }

    #[test]
    fn no_anchor_keeps_odometry() {
        let (_, frames) = drifting(20);
        let r = solve_reference_poses(&frames, &[], &AdjustmentNoise::default());
        assert_eq!(r.alignment, Alignment::Odometry);
        assert_eq!(r.world_from_vehicle[7], frames[7].odom);
    }

    #[test]
    fn one_anchor_is_a_rigid_alignment() {
        let (truth, frames) = drifting(20);
        let r = solve_reference_poses(
            &frames,
            &[anchor(&frames, &truth, 5, true)],
            &AdjustmentNoise::default(),
        );
        assert_eq!(r.alignment, Alignment::Rigid);
        let p = r.world_from_vehicle[5].unwrap();
        assert!(p.distance(&truth[5]) < 1e-9 && angle_diff(p.theta, truth[5].theta).abs() < 1e-9);
        // Relative poses are odometry's.
        let rel = r.world_from_vehicle[5]
            .unwrap()
            .between(&r.world_from_vehicle[6].unwrap());
        let odo = frames[5].odom.unwrap().between(&frames[6].odom.unwrap());
        assert!((rel.x - odo.x).abs() < 1e-9 && (rel.theta - odo.theta).abs() < 1e-9);
        // A lone heading-free anchor only translates.
        let r = solve_reference_poses(
            &frames,
            &[anchor(&frames, &truth, 5, false)],
            &AdjustmentNoise::default(),
        );
        let p = r.world_from_vehicle[5].unwrap();
        assert!(p.distance(&truth[5]) < 1e-9);
        assert!(angle_diff(p.theta, frames[5].odom.unwrap().theta).abs() < 1e-12);
    }

    #[test]
    fn several_anchors_spread_the_drift() {
        let (truth, frames) = drifting(400);
        let anchors: Vec<Anchor> = [0, 100, 200, 300, 399]
            .iter()
            .map(|&i| anchor(&frames, &truth, i, i % 200 == 0))
            .collect();
        let rigid = solve_reference_poses(&frames, &anchors[..1], &AdjustmentNoise::default());
        let r = solve_reference_poses(&frames, &anchors, &AdjustmentNoise::default());
        assert!(
            matches!(r.alignment, Alignment::LeastSquares { .. }),
            "{:?}",
            r.alignment
        );
        let rms = |poses: &[Option<Pose2>]| {
            (poses
                .iter()
                .zip(&truth)
                .map(|(p, t)| p.unwrap().distance(t).powi(2))
                .sum::<f64>()
                / truth.len() as f64)
                .sqrt()
        };
        let (before, after) = (rms(&rigid.world_from_vehicle), rms(&r.world_from_vehicle));
        assert!(
            after < 0.1 * before && after < 0.05,
            "rigid {before} m, adjusted {after} m"
        );
        for a in &anchors {
            let i: usize = a.frame_id[1..].parse().unwrap();
            assert!(r.world_from_vehicle[i].unwrap().distance(&truth[i]) < 0.03);
        }
    }

    #[test]
    fn cameras_at_one_instant_share_a_pose() {
        let (truth, mut frames) = drifting(10);
        let mut twin = frames[4].clone();
        twin.frame_id = "twin".into();
        twin.camera = 1;
        frames.push(twin);
        let r = solve_reference_poses(
            &frames,
            &[
                anchor(&frames, &truth, 0, true),
                anchor(&frames, &truth, 9, true),
            ],
            &AdjustmentNoise::default(),
        );
        assert_eq!(r.world_from_vehicle[4], r.world_from_vehicle[10]);
    }
}
