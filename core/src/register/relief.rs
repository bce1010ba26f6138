//! The ceiling's depth along a survey, pieced together from the registrations' depth
//! steps, and each registration's length corrected by it. On a back that is not the
//! plane the mosaic assumes, a registration measures the camera's motion scaled by `h /
//! Z` of the ceiling's depth `Z` over the two footprints: a few tenths of a percent for
//! centimetres of relief, correlated over metres, which is what bends a chain of
//! registrations between anchors. Each pair's affine misfit says how much the depth
//! changes from one footprint to the next; summed along the survey that gives the depth
//! under every frame up to a constant, taken to be the plane's.

use super::Registration;
use nalgebra::DVector;
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
use std::collections::HashMap;

/// Prior standard deviation of a frame's depth offset from the plane, metres: what the
/// ceiling's relief is, averaged over a footprint. It holds each connected stretch's
/// mean near the plane, and keeps the steps' own errors from adding up over a long
/// stretch into a depth the relief does not have.
const PRIOR_SIGMA_M: f64 = 0.003;
/// No depth step is trusted below this standard deviation, metres.
const STEP_SIGMA_FLOOR_M: f64 = 0.000_2;
/// Depth steps whose residual exceeds this many sigmas are down-weighted (Huber).
const HUBER_K: f64 = 2.0;

/// The depth offset of the ceiling over each frame's footprint from the plane, metres,
/// from the depth steps by least squares with a Huber loss (one misfit gone wrong is
/// outvoted by its neighbours' steps instead of bending the profile), each frame held
/// towards the plane by [`PRIOR_SIGMA_M`]; `None` for frames no registration measured a
/// depth step of.
pub fn depth_profile(edges: &[Registration], frames: usize) -> Vec<Option<f64>> {
    // Each frame with a step gets an unknown, in the order the steps name them.
    let mut index: HashMap<usize, usize> = HashMap::new();
    let mut unknown = |frame: usize| {
        let n = index.len();
        *index.entry(frame).or_insert(n)
    };
    // (unknown of `from`, unknown of `to`, step, sigma)
    let steps: Vec<(usize, usize, f64, f64)> = edges
        .iter()
        .filter_map(|e| {
            let s = e.depth_step?;
            let (a, b) = (e.pair.from, e.pair.to);
            (s.metres.is_finite() && s.sigma_m.is_finite() && a != b && a < frames && b < frames)
                .then(|| {
                    (
                        unknown(a),
                        unknown(b),
                        s.metres,
                        s.sigma_m.max(STEP_SIGMA_FLOOR_M),
                    )
                })
        })
        .collect();
    let n = index.len();
    let mut out = vec![None; frames];
    if n == 0 {
        return out;
    }
    let mut weights: Vec<f64> = steps.iter().map(|s| 1.0 / (s.3 * s.3)).collect();
    let mut depth = DVector::<f64>::zeros(n);
    let prior = 1.0 / (PRIOR_SIGMA_M * PRIOR_SIGMA_M);
    for _ in 0..4 {
        let mut coo = CooMatrix::<f64>::new(n, n);
        let mut rhs = DVector::<f64>::zeros(n);
        for i in 0..n {
            coo.push(i, i, prior);
        }
        for (&(i, j, step, _), &w) in steps.iter().zip(&weights) {
            coo.push(i, i, w);
            coo.push(j, j, w);
            coo.push(i, j, -w);
            coo.push(j, i, -w);
            rhs[i] -= w * step;
            rhs[j] += w * step;
        }
        let Ok(cholesky) = CscCholesky::factor(&CscMatrix::from(&coo)) else {
            return out;
        };
        depth = cholesky.solve(&rhs).column(0).into_owned();
        for (&(i, j, step, sigma), w) in steps.iter().zip(weights.iter_mut()) {
            let normalised = ((depth[j] - depth[i] - step) / sigma).abs();
            let huber = if normalised <= HUBER_K {
                1.0
            } else {
                HUBER_K / normalised
            };
            *w = huber / (sigma * sigma);
        }
    }
    for (&frame, &i) in &index {
        if let Some(slot) = out.get_mut(frame) {
            *slot = Some(depth[i]);
        }
    }
    out
}

/// Each registration's motion scaled by `Z / h` of the mean depth offset of its two
/// frames (relative to the profile's mean), with `ceiling_distance_m(frame)` the
/// camera's nominal distance `h` to the ceiling. Edges with a frame of no depth keep
/// their length.
pub fn correct_lengths(
    edges: &mut [Registration],
    depth: &[Option<f64>],
    ceiling_distance_m: impl Fn(usize) -> f64,
) {
    let (sum, count) = depth
        .iter()
        .flatten()
        .fold((0.0, 0usize), |(sum, count), d| (sum + d, count + 1));
    if count == 0 {
        return;
    }
    let mean = sum / count as f64;
    for e in edges.iter_mut() {
        let (Some(Some(a)), Some(Some(b))) = (depth.get(e.pair.from), depth.get(e.pair.to)) else {
            continue;
        };
        let h = ceiling_distance_m(e.pair.to);
        if !(h.is_finite() && h > 0.0) {
            continue;
        }
        let scale = 1.0 + ((a + b) / 2.0 - mean) / h;
        e.from_from_to.x *= scale;
        e.from_from_to.y *= scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;
    use crate::register::{DepthStep, Pair};

    fn edge(from: usize, to: usize, step_m: Option<f64>) -> Registration {
        Registration {
            pair: Pair {
                from,
                to,
                loop_closure: false,
            },
            from_from_to: Pose2::new(0.25 * (to - from) as f64, 0.01, 0.0),
            sigma_m: 0.0005,
            sigma_across_m: 0.0005,
            sigma_rad: 0.0005,
            confidence: 0.5,
            score: 10.0,
            depth_step: step_m.map(|metres| DepthStep {
                metres,
                sigma_m: 0.0005,
            }),
        }
    }

    /// A ceiling up to 5 mm deeper or shallower than the plane, as each frame's
    /// footprint sees it.
    fn relief(frames: usize) -> Vec<f64> {
        (0..frames)
            .map(|i| 0.003 * (i as f64 * 0.3).sin() - 0.002 * (i as f64 * 0.11).cos())
            .collect()
    }

    /// Each frame with the next and the one after, each step exact.
    fn chain(truth: &[f64]) -> Vec<Registration> {
        (0..truth.len())
            .flat_map(|a| [a + 1, a + 2].map(move |b| (a, b)))
            .filter(|&(_, b)| b < truth.len())
            .map(|(a, b)| edge(a, b, Some(truth[b] - truth[a])))
            .collect()
    }

    fn centred(v: &[f64]) -> Vec<f64> {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| x - mean).collect()
    }

    fn worst_difference(estimated: &[Option<f64>], truth: &[f64]) -> f64 {
        let estimated: Vec<f64> = estimated.iter().map(|d| d.unwrap_or(f64::NAN)).collect();
        centred(&estimated)
            .iter()
            .zip(centred(truth))
            .map(|(e, t)| (e - t).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn exact_depth_steps_give_the_relief_up_to_a_constant() {
        let truth = relief(40);
        let depth = depth_profile(&chain(&truth), 40);
        let worst = worst_difference(&depth, &truth);
        // The prior shrinks only the profile's slowest part, by a few percent of its
        // 1 cm range.
        assert!(worst < 0.000_6, "worst {worst} m");
    }

    #[test]
    fn a_wrong_depth_step_is_outvoted() {
        let truth = relief(40);
        let mut edges = chain(&truth);
        let wrong = edges
            .iter()
            .position(|e| e.pair.from == 20 && e.pair.to == 21);
        if let Some(step) = wrong.and_then(|k| edges[k].depth_step.as_mut()) {
            step.metres += 0.03;
        }
        let depth = depth_profile(&edges, 40);
        let worst = worst_difference(&depth, &truth);
        assert!(wrong.is_some());
        assert!(worst < 0.000_8, "worst {worst} m");
    }

    #[test]
    fn frames_without_a_depth_step_have_no_depth() {
        let mut edges = chain(&relief(10));
        edges.push(edge(12, 13, None));
        let depth = depth_profile(&edges, 15);
        assert!(depth[..10].iter().all(Option::is_some));
        assert!(depth[10..].iter().all(Option::is_none));
        // Steps naming frames beyond the survey are ignored, not indexed.
        let depth = depth_profile(&[edge(3, 40, Some(0.01))], 10);
        assert!(depth.iter().all(Option::is_none));
    }

    #[test]
    fn each_length_is_scaled_by_its_frames_depth() {
        let mut edges = vec![edge(0, 1, None), edge(1, 2, None), edge(2, 3, None)];
        let before = edges.clone();
        // Mean depth 0.01 m over the frames that have one.
        let depth = [Some(0.0), Some(0.02), Some(0.01), None];
        correct_lengths(&mut edges, &depth, |_| 2.0);
        // (0 + 0.02) / 2 - 0.01 = 0: unchanged.
        assert_eq!(edges[0].from_from_to, before[0].from_from_to);
        // (0.02 + 0.01) / 2 - 0.01 = 0.005 m deeper on a 2 m ceiling: 0.25 % longer.
        let scale = 1.0 + 0.005 / 2.0;
        assert!((edges[1].from_from_to.x - before[1].from_from_to.x * scale).abs() < 1e-12);
        assert!((edges[1].from_from_to.y - before[1].from_from_to.y * scale).abs() < 1e-12);
        assert_eq!(edges[1].from_from_to.theta, before[1].from_from_to.theta);
        // Frame 3 has no depth: its edge keeps its length.
        assert_eq!(edges[2].from_from_to, before[2].from_from_to);
    }
}
