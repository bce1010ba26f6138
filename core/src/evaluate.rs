//! The evaluation protocol (spec §4.5): errors of coarse, refined and final poses
//! against ground truth (mean, median, 95th percentile), the mean error reduction,
//! refinements applied and harmful, and how well confidence predicts success (ROC
//! AUC for `refined error < 0.10 m`). Queries without a coarse estimate get one
//! simulated from ground truth with Gaussian noise and a fixed seed.

use crate::geometry::{Pose2, angle_diff, wrap_angle};
use crate::rng::Rng;
use serde::Serialize;

/// Mean, median and 95th percentile of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    /// How many values it summarises.
    pub count: usize,
}

impl Stats {
    /// The statistics of the finite values, `None` when there are none (an empty set
    /// has no mean: reports say "none", never 0 or NaN).
    pub fn of(values: &[f64]) -> Option<Stats> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        Some(Stats {
            mean,
            median: percentile(&v, 0.5),
            p95: percentile(&v, 0.95),
            count: v.len(),
        })
    }
}

/// `n / d`, `None` for an empty denominator.
pub fn fraction(n: usize, d: usize) -> Option<f64> {
    (d > 0).then(|| n as f64 / d as f64)
}

/// Serialises a figure that an empty set does not have as the string `"none"`, so a
/// report never holds NaN, nor a `null` beside numbers (`#[serde(serialize_with)]`).
pub fn or_none<T: Serialize, S: serde::Serializer>(
    value: &Option<T>,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    match value {
        Some(v) => v.serialize(serializer),
        None => serializer.serialize_str("none"),
    }
}

/// A figure for people: `show(value)`, or "none" when there is none.
pub fn or_none_text<T>(value: Option<T>, show: impl FnOnce(T) -> String) -> String {
    value.map(show).unwrap_or_else(|| "none".into())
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

impl CoarseNoise {
    /// The noise as the sigmas of the coarse poses it simulates.
    pub fn sigma(&self) -> crate::survey::CoarseSigma {
        crate::survey::CoarseSigma {
            axial_m: self.axial_m,
            traverse_m: self.traverse_m,
            theta_rad: self.heading_rad,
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
    #[serde(serialize_with = "or_none")]
    pub coarse_error_m: Option<Stats>,
    #[serde(serialize_with = "or_none")]
    pub refined_error_m: Option<Stats>,
    #[serde(serialize_with = "or_none")]
    pub final_error_m: Option<Stats>,
    /// `1 - mean(final) / mean(coarse)`; none without queries or with zero coarse error.
    #[serde(serialize_with = "or_none")]
    pub mean_error_reduction: Option<f64>,
    /// None when every query succeeded, or none did.
    #[serde(serialize_with = "or_none")]
    pub confidence_auc: Option<f64>,
    /// Of the queries whose best fit is within [`CLOSE_M`] of the truth, the fraction
    /// applied: how many good fits the confidence lets through.
    #[serde(serialize_with = "or_none")]
    pub close_fits_applied: Option<f64>,
    /// Confidence against the observed rate of success (best fit within [`SUCCESS_M`]),
    /// in ten bins of confidence: a calibrated confidence lies on the diagonal.
    pub reliability: Vec<ReliabilityBin>,
    pub heading_error_deg: HeadingErrors,
}

/// One bin of a reliability diagram.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct ReliabilityBin {
    /// The bin's confidences, `from <= c < to` (the last bin includes 1).
    pub from: f64,
    pub to: f64,
    /// Mean confidence of the queries in it.
    pub predicted: f64,
    /// Fraction of them whose best fit is within [`SUCCESS_M`] of the truth.
    pub observed: f64,
    pub queries: usize,
}

/// The reliability diagram of `confidences` against `successes`, in `bins` equal bins
/// of [0, 1]; empty bins are left out.
pub fn reliability(confidences: &[f64], successes: &[bool], bins: usize) -> Vec<ReliabilityBin> {
    let bins = bins.max(1);
    let mut sums = vec![(0.0, 0usize, 0usize); bins];
    for (&c, &ok) in confidences.iter().zip(successes) {
        if !c.is_finite() {
            continue;
        }
        let k = ((c.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        sums[k].0 += c;
        sums[k].1 += ok as usize;
        sums[k].2 += 1;
    }
    sums.iter()
        .enumerate()
        .filter(|(_, s)| s.2 > 0)
        .map(|(k, &(sum, ok, n))| ReliabilityBin {
            from: k as f64 / bins as f64,
            to: (k + 1) as f64 / bins as f64,
            predicted: sum / n as f64,
            observed: ok as f64 / n as f64,
            queries: n,
        })
        .collect()
}

impl Summary {
    /// The summary in one line for people, "none" where a figure has no values.
    pub fn describe(&self) -> String {
        let m = |s: Option<Stats>, pick: fn(&Stats) -> f64| {
            or_none_text(s, |s| format!("{:.3} m", pick(&s)))
        };
        format!(
            "mean error coarse {}, final {} (reduction {}), median final {}, {} applied, {} harmful, confidence AUC {}, fits within 2 cm applied {}",
            m(self.coarse_error_m, |s| s.mean),
            m(self.final_error_m, |s| s.mean),
            or_none_text(self.mean_error_reduction, |r| format!("{:.0}%", 100.0 * r)),
            m(self.final_error_m, |s| s.median),
            self.applied,
            self.harmful,
            or_none_text(self.confidence_auc, |a| format!("{a:.3}")),
            or_none_text(self.close_fits_applied, |a| format!("{:.0}%", 100.0 * a)),
        )
    }
}

/// Heading errors (degrees) of coarse, refined and final poses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HeadingErrors {
    #[serde(serialize_with = "or_none")]
    pub coarse: Option<Stats>,
    #[serde(serialize_with = "or_none")]
    pub refined: Option<Stats>,
    #[serde(rename = "final", serialize_with = "or_none")]
    pub final_: Option<Stats>,
}

/// Refined errors below this count as successes for the confidence AUC.
pub const SUCCESS_M: f64 = 0.10;

/// Best fits this close to the truth are good fits that should be applied.
pub const CLOSE_M: f64 = 0.02;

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
    let close: Vec<&Evaluated> = results
        .iter()
        .zip(&refined)
        .filter(|(_, e)| **e < CLOSE_M)
        .map(|(r, _)| r)
        .collect();
    Summary {
        queries: results.len(),
        applied: results.iter().filter(|r| r.applied).count(),
        harmful,
        coarse_error_m: coarse_stats,
        refined_error_m: Stats::of(&refined),
        final_error_m: final_stats,
        mean_error_reduction: match (coarse_stats, final_stats) {
            (Some(c), Some(f)) if c.mean > 0.0 => Some(1.0 - f.mean / c.mean),
            _ => None,
        },
        confidence_auc: roc_auc(&confidences, &labels),
        close_fits_applied: fraction(close.iter().filter(|r| r.applied).count(), close.len()),
        reliability: reliability(&confidences, &labels, 10),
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
        let s = Stats::of(&[4.0, 1.0, 3.0, 2.0, 5.0]).unwrap();
        assert_eq!(s.mean, 3.0);
        assert_eq!(s.median, 3.0);
        assert!((s.p95 - 4.8).abs() < 1e-12);
        assert_eq!(s.count, 5);
        assert_eq!(Stats::of(&[]), None);
        assert_eq!(Stats::of(&[f64::NAN]), None);
    }

    #[test]
    fn an_empty_summary_says_none() {
        let s = summarise(&[]);
        let json = serde_json::to_value(&s).unwrap();
        for key in [
            "coarse_error_m",
            "refined_error_m",
            "final_error_m",
            "mean_error_reduction",
            "confidence_auc",
            "close_fits_applied",
        ] {
            assert_eq!(json[key], "none", "{key}");
        }
        assert_eq!(json["heading_error_deg"]["final"], "none");
        assert!(!json.to_string().contains("null") && !json.to_string().contains("NaN"));
        assert_eq!(
            s.describe(),
            "mean error coarse none, final none (reduction none), median final none, 0 applied, 0 harmful, confidence AUC none, fits within 2 cm applied none"
        );
    }

    #[test]
    fn reliability_bins_confidence_against_success() {
        let confidences = [0.05, 0.15, 0.12, 0.95, 1.0, 0.92, f64::NAN];
        let successes = [false, false, true, true, true, false, true];
        let bins = reliability(&confidences, &successes, 10);
        assert_eq!(bins.len(), 3, "{bins:?}");
        assert_eq!(
            (bins[0].from, bins[0].queries, bins[0].observed),
            (0.0, 1, 0.0)
        );
        assert_eq!((bins[1].queries, bins[1].observed), (2, 0.5));
        assert!((bins[1].predicted - 0.135).abs() < 1e-12);
        // 1.0 falls in the last bin.
        assert_eq!((bins[2].from, bins[2].to, bins[2].queries), (0.9, 1.0, 3));
        assert!((bins[2].observed - 2.0 / 3.0).abs() < 1e-12);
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
            (s.mean_error_reduction.unwrap() - (1.0 - (0.01 + 0.5 + 0.4) / 3.0 / (1.0 / 3.0)))
                .abs()
                < 1e-12
        );
        assert_eq!(s.confidence_auc, Some(1.0));
    }
}
