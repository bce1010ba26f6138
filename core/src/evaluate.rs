//! The evaluation protocol (spec §4.5): errors of coarse, refined and final poses
//! against ground truth (mean, median, 95th percentile), the mean error reduction,
//! refinements applied and harmful, and how well confidence predicts success (ROC
//! AUC for `refined error < 0.10 m`). Queries without a coarse estimate get one
//! simulated from ground truth with Gaussian noise and a fixed seed.

use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::rng::Rng;
use serde::Serialize;

/// Mean, median and 95th percentile of a sample (NaN-free; empty gives zeros).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
}

impl Stats {
    pub fn of(values: &[f64]) -> Stats {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Stats::default();
        }
        v.sort_by(f64::total_cmp);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        Stats {
            mean,
            median: percentile(&v, 0.5),
            p95: percentile(&v, 0.95),
        }
    }
}

/// Linear-interpolated percentile of sorted values.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// ROC AUC of `scores` for the positives `labels` (ties count half); `None` when one
/// class is missing.
pub fn roc_auc(scores: &[f64], labels: &[bool]) -> Option<f64> {
    let pos: Vec<f64> = scores
        .iter()
        .zip(labels)
        .filter(|(_, l)| **l)
        .map(|(s, _)| *s)
        .collect();
    let neg: Vec<f64> = scores
        .iter()
        .zip(labels)
        .filter(|(_, l)| !**l)
        .map(|(s, _)| *s)
        .collect();
    if pos.is_empty() || neg.is_empty() {
        return None;
    }
    let mut wins = 0.0;
    for p in &pos {
        for n in &neg {
            wins += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    Some(wins / (pos.len() * neg.len()) as f64)
}

/// Noise of simulated coarse estimates: axial and traverse metres, heading radians.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CoarseNoise {
    pub axial_m: f64,
    pub traverse_m: f64,
    pub heading_rad: f64,
    pub seed: u64,
}

impl Default for CoarseNoise {
    fn default() -> Self {
        Self {
            axial_m: 0.5,
            traverse_m: 0.2,
            heading_rad: 3f64.to_radians(),
            seed: 1,
        }
    }
}

/// A coarse estimate simulated from ground truth for the `index`-th query.
pub fn simulated_coarse(gt: Pose2, noise: &CoarseNoise, index: usize) -> Pose2 {
    let mut rng = Rng::derive(noise.seed, 0xc0a5 + index as u64);
    let (axial, traverse) = (rng.gauss(noise.axial_m), rng.gauss(noise.traverse_m));
    let [dx, dy] = gt.rotate([axial, traverse]);
    Pose2::new(
        gt.x + dx,
        gt.y + dy,
        wrap_angle(gt.theta + rng.gauss(noise.heading_rad)),
    )
}

/// One evaluated query.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    pub coarse: Pose2,
    pub refined: Pose2,
    pub final_pose: Pose2,
    pub gt: Pose2,
    pub applied: bool,
    pub confidence: f64,
}

/// The summary of spec §4.5 (keys as in `timtam eval`'s JSON).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub queries: usize,
    pub applied: usize,
    pub harmful: usize,
    pub coarse_error_m: Stats,
    pub refined_error_m: Stats,
    pub final_error_m: Stats,
    pub mean_error_reduction: f64,
    pub confidence_auc: Option<f64>,
    pub heading_error_deg: HeadingErrors,
}

/// Heading errors (degrees) of coarse, refined and final poses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HeadingErrors {
    pub coarse: Stats,
    pub refined: Stats,
    #[serde(rename = "final")]
    pub final_: Stats,
}

/// Refined errors below this count as successes for the confidence AUC.
pub const SUCCESS_M: f64 = 0.10;

pub fn summarise(results: &[Evaluated]) -> Summary {
    let err = |p: &Pose2, g: &Pose2| p.distance(g);
    let deg = |p: &Pose2, g: &Pose2| angle_diff(p.theta, g.theta).abs().to_degrees();
    let coarse: Vec<f64> = results.iter().map(|r| err(&r.coarse, &r.gt)).collect();
    let refined: Vec<f64> = results.iter().map(|r| err(&r.refined, &r.gt)).collect();
    let final_: Vec<f64> = results.iter().map(|r| err(&r.final_pose, &r.gt)).collect();
    let coarse_stats = Stats::of(&coarse);
    let final_stats = Stats::of(&final_);
    let harmful = results
        .iter()
        .zip(coarse.iter().zip(&final_))
        .filter(|(r, (c, f))| r.applied && f > c)
        .count();
    let labels: Vec<bool> = refined.iter().map(|e| *e < SUCCESS_M).collect();
    let confidences: Vec<f64> = results.iter().map(|r| r.confidence).collect();
    Summary {
        queries: results.len(),
        applied: results.iter().filter(|r| r.applied).count(),
        harmful,
        coarse_error_m: coarse_stats,
        refined_error_m: Stats::of(&refined),
        final_error_m: final_stats,
        mean_error_reduction: if coarse_stats.mean > 0.0 {
            1.0 - final_stats.mean / coarse_stats.mean
        } else {
            0.0
        },
        confidence_auc: roc_auc(&confidences, &labels),
        heading_error_deg: HeadingErrors {
            coarse: Stats::of(
                &results
                    .iter()
                    .map(|r| deg(&r.coarse, &r.gt))
                    .collect::<Vec<_>>(),
            ),
            refined: Stats::of(
                &results
                    .iter()
                    .map(|r| deg(&r.refined, &r.gt))
                    .collect::<Vec<_>>(),
            ),
            final_: Stats::of(
                &results
                    .iter()
                    .map(|r| deg(&r.final_pose, &r.gt))
                    .collect::<Vec<_>>(),
            ),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_and_percentiles() {
        let s = Stats::of(&[4.0, 1.0, 3.0, 2.0, 5.0]);
        assert_eq!(s.mean, 3.0);
        assert_eq!(s.median, 3.0);
        assert!((s.p95 - 4.8).abs() < 1e-12);
        assert_eq!(Stats::of(&[]), Stats::default());
    }

    #[test]
    fn auc_counts_ordered_pairs() {
        assert_eq!(
            roc_auc(&[0.9, 0.8, 0.1, 0.2], &[true, true, false, false]),
            Some(1.0)
        );
        assert_eq!(
            roc_auc(&[0.1, 0.2, 0.9, 0.8], &[true, true, false, false]),
            Some(0.0)
        );
        assert_eq!(roc_auc(&[0.5, 0.5], &[true, false]), Some(0.5));
        assert_eq!(roc_auc(&[0.5], &[true]), None);
    }

    #[test]
    fn simulated_coarse_is_deterministic_and_scaled() {
        let gt = Pose2::new(1.0, 2.0, 0.5);
        let noise = CoarseNoise::default();
        assert_eq!(
            simulated_coarse(gt, &noise, 3),
            simulated_coarse(gt, &noise, 3)
        );
        let n = 4000;
        let (mut axial, mut traverse) = (0.0, 0.0);
        for i in 0..n {
            let c = simulated_coarse(gt, &noise, i);
            let d = Pose2::new(gt.x, gt.y, gt.theta)
                .inverse()
                .transform([c.x, c.y]);
            axial += d[0] * d[0];
            traverse += d[1] * d[1];
        }
        let (sa, st) = ((axial / n as f64).sqrt(), (traverse / n as f64).sqrt());
        assert!(
            (sa - 0.5).abs() < 0.03 && (st - 0.2).abs() < 0.015,
            "{sa} {st}"
        );
    }

    #[test]
    fn summary_counts_harmful_and_reduction() {
        let gt = Pose2::new(0.0, 0.0, 0.0);
        let r = |c: f64, f: f64, applied: bool, conf: f64| Evaluated {
            coarse: Pose2::new(c, 0.0, 0.0),
            refined: Pose2::new(f, 0.0, 0.0),
            final_pose: Pose2::new(if applied { f } else { c }, 0.0, 0.0),
            gt,
            applied,
            confidence: conf,
        };
        let s = summarise(&[
            r(0.4, 0.01, true, 0.5),
            r(0.2, 0.5, true, 0.05),
            r(0.4, 0.3, false, 0.01),
        ]);
        assert_eq!((s.queries, s.applied, s.harmful), (3, 2, 1));
        assert!(
            (s.mean_error_reduction - (1.0 - (0.01 + 0.5 + 0.4) / 3.0 / (1.0 / 3.0))).abs() < 1e-12
        );
        assert_eq!(s.confidence_auc, Some(1.0));
    }
}
