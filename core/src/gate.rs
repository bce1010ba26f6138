//! The refinement's gate: the logistic model that turns what a search saw of its best
//! fit into the probability that the fit is within 10 cm of the truth, the record a map
//! keeps when it calibrates that model on its own ceiling (`gate` in `map.json`), and
//! where a model is valid. The features themselves are the refinement's
//! (`refine::FitFeatures`); the held-out frames a map calibrates on are
//! `pipeline::calibrate`'s.

use crate::evaluate::ReliabilityBin;
use crate::params::{ConfidenceKind, FieldError, Params, ScoreKind};
use serde::{Deserialize, Serialize};

/// How many inputs the model reads (`refine::FitFeatures::inputs`).
pub const INPUTS: usize = 7;

/// A logistic model on the fit's inputs: `p = 1 / (1 + exp(-(bias + weights · x)))`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceModel {
    pub weights: [f64; INPUTS],
    pub bias: f64,
}

impl Default for ConfidenceModel {
    fn default() -> Self {
        Self::SHIPPED
    }
}

impl ConfidenceModel {
    /// Fitted on rendered photographs (five textures, pinhole and fisheye, two seeds) by
    /// `scripts/calibrate_confidence.py`, for `paper_sad` at 1 cm/px.
    pub const SHIPPED: ConfidenceModel = ConfidenceModel {
        weights: [53.83, -3.765, -0.5687, 14.44, 4.183, 0.8306, -1.412],
        bias: 6.466,
    };

    /// The log-odds of success for `inputs`.
    pub fn log_odds(&self, inputs: &[f64; INPUTS]) -> f64 {
        self.bias
            + inputs
                .iter()
                .zip(self.weights)
                .map(|(x, w)| x * w)
                .sum::<f64>()
    }

    /// The probability of success for `inputs`; 0 where it is not finite.
    pub fn probability(&self, inputs: &[f64; INPUTS]) -> f64 {
        let z = self.log_odds(inputs);
        if z.is_finite() {
            1.0 / (1.0 + (-z).exp())
        } else {
            0.0
        }
    }

    /// The model fitted to `samples` (inputs, success, weight) by Newton's method on
    /// the weighted log-likelihood with a Gaussian prior of precision `prior_weight`
    /// centred on `prior`: with few samples it stays near the prior, with many it
    /// follows them. None where the samples are empty or the iteration does not settle.
    pub fn fit(
        samples: &[([f64; INPUTS], bool, f64)],
        prior: &ConfidenceModel,
        prior_weight: f64,
    ) -> Option<ConfidenceModel> {
        const N: usize = INPUTS + 1;
        if samples.is_empty() || !(prior_weight.is_finite() && prior_weight > 0.0) {
            return None;
        }
        let theta0 = nalgebra::SVector::<f64, N>::from_fn(|i, _| {
            if i < INPUTS {
                prior.weights[i]
            } else {
                prior.bias
            }
        });
        let row = |x: &[f64; INPUTS]| {
            nalgebra::SVector::<f64, N>::from_fn(|i, _| if i < INPUTS { x[i] } else { 1.0 })
        };
        let rows: Vec<(nalgebra::SVector<f64, N>, f64, f64)> = samples
            .iter()
            .filter(|s| s.2.is_finite() && s.2 > 0.0)
            .map(|(x, ok, weight)| (row(x), f64::from(u8::from(*ok)), *weight))
            .collect();
        if rows.is_empty() {
            return None;
        }
        // The negative log-posterior: `ln(1 + e^z) - y z` summed, plus the prior.
        let objective = |theta: &nalgebra::SVector<f64, N>| {
            let data: f64 = rows
                .iter()
                .map(|(a, y, weight)| {
                    let z = theta.dot(a);
                    let softplus = if z > 30.0 { z } else { z.exp().ln_1p() };
                    weight * (softplus - y * z)
                })
                .sum();
            data + 0.5 * prior_weight * (theta - theta0).norm_squared()
        };
        let mut theta = theta0;
        let mut value = objective(&theta);
        for _ in 0..200 {
            let mut gradient = (theta - theta0) * prior_weight;
            let mut hessian = nalgebra::SMatrix::<f64, N, N>::identity() * prior_weight;
            for (a, y, weight) in &rows {
                let p = 1.0 / (1.0 + (-theta.dot(a)).exp());
                gradient += a * (weight * (p - y));
                hessian += a * a.transpose() * (weight * p * (1.0 - p));
            }
            let step = hessian.cholesky()?.solve(&gradient);
            // Newton's step, halved until the objective falls (far from the optimum a
            // full step overshoots where the probabilities saturate).
            let mut scale = 1.0;
            let mut next = theta - step;
            let mut next_value = objective(&next);
            // A NaN objective counts as no descent.
            let falls = |v: f64| v.partial_cmp(&value).is_some_and(|o| o.is_le());
            while !falls(next_value) && scale > 1e-6 {
                scale *= 0.5;
                next = theta - step * scale;
                next_value = objective(&next);
            }
            if !falls(next_value) || !next.iter().all(|v| v.is_finite()) {
                return None;
            }
            let settled = (step * scale).amax() < 1e-8
                || (scale == 1.0 && value - next_value < 1e-12 * value.abs().max(1.0));
            theta = next;
            value = next_value;
            if settled {
                let mut weights = [0.0; INPUTS];
                weights.copy_from_slice(&theta.as_slice()[..INPUTS]);
                return Some(ConfidenceModel {
                    weights,
                    bias: theta[INPUTS],
                });
            }
        }
        None
    }
}

/// Where a map's gate model comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateSource {
    /// Fitted on the map's own held-out frames: it predicted them better than the
    /// shipped model did.
    Fitted,
    /// The shipped model, checked on the map's held-out frames: too few of them failed
    /// to fit another, or the fit predicted them no better.
    Shipped,
}

/// What a map's calibration of its gate found (`gate` in `map.json`): the model its
/// refinements use, what it is valid for, and how well it predicted the map's own
/// held-out frames, refined as queries from perturbed poses whose truth is known.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GateCalibration {
    pub source: GateSource,
    pub model: ConfidenceModel,
    /// The score, resolution and matched footprint the model was calibrated with:
    /// refinements with others are refused ([`check`]).
    pub score: ScoreKind,
    pub resolution_m: f64,
    pub query_size_m: [f64; 2],
    /// The threshold the figures below are given at.
    pub threshold: f64,
    /// Reference frames held out of the mosaic and refined as queries.
    pub held_out_frames: usize,
    /// Their refinements (each frame from several perturbed poses), and how many of the
    /// best fits were within 10 cm of the frame's pose.
    pub pseudo_queries: usize,
    pub successes: usize,
    /// Of the pseudo-queries the model applies at `threshold`: how many, and how many of
    /// those are further than 10 cm from the truth.
    pub applied: usize,
    pub applied_wrong: usize,
    /// The same two for the shipped model on the same pseudo-queries.
    pub shipped_applied: usize,
    pub shipped_applied_wrong: usize,
    /// Of the best fits within 2 cm of the truth, the fraction applied.
    pub close_fits_applied: Option<f64>,
    /// The model's reliability on the held-out frames, each predicted by a model fitted
    /// without its half (two folds) where the model is the map's own.
    pub reliability: Vec<ReliabilityBin>,
    /// Mean squared error of the predicted probabilities (Brier score): the chosen
    /// model's, cross-validated, and the shipped model's on the same frames.
    pub brier: f64,
    pub shipped_brier: f64,
    /// ROC AUC of the confidence for success; None where every fit succeeded or none.
    pub auc: Option<f64>,
}

impl GateCalibration {
    /// Where the model comes from, in words.
    pub fn source_text(&self) -> &'static str {
        match self.source {
            GateSource::Fitted => "the map's own model (it predicted the held-out frames better)",
            GateSource::Shipped => "the shipped model, checked on the map's held-out frames",
        }
    }

    /// What the held-out frames showed, in two lines for people.
    pub fn summary(&self) -> [String; 2] {
        [
            format!(
                "{} frames held out, {} pseudo-queries, {} within 10 cm; at {:.2}: {} applied, {} of them wrong; fits within 2 cm applied {}",
                self.held_out_frames,
                self.pseudo_queries,
                self.successes,
                self.threshold,
                self.applied,
                self.applied_wrong,
                self.close_fits_applied
                    .map_or("none".into(), |f| format!("{:.1} %", 100.0 * f)),
            ),
            format!(
                "Brier score {:.4}; the shipped model's {:.4}, applying {} ({} wrong); AUC {}",
                self.brier,
                self.shipped_brier,
                self.shipped_applied,
                self.shipped_applied_wrong,
                self.auc
                    .map_or("none (every fit succeeded, or none)".into(), |a| format!(
                        "{a:.3}"
                    )),
            ),
        ]
    }
}

/// Where a refinement with `params` can use the calibrated confidence: with the map's
/// own calibration where it has one, else with the shipped model. The error names the
/// parameter that leaves the model's ground.
pub fn check(params: &Params, calibration: Option<&GateCalibration>) -> Result<(), FieldError> {
    if params.refine.confidence != ConfidenceKind::Calibrated {
        return Ok(());
    }
    match calibration {
        Some(c) => Ground::of(c).check(params),
        None => SHIPPED_GROUND.check(params),
    }
}

/// What a model holds for: its score, and the ranges of resolution (m a pixel) and of
/// the matched footprint (width along, height across, metres).
struct Ground {
    /// Whose model, and what to do outside its ground, for the refusal.
    whose: &'static str,
    remedy: &'static str,
    score: ScoreKind,
    resolution_m: (f64, f64),
    query_m: [(f64, f64); 2],
}

/// The ground of the shipped model.
const SHIPPED_GROUND: Ground = Ground {
    whose: "the shipped gate is fitted",
    remedy: "calibrate the map's own gate (`timtam calibrate MAP SURVEY`) or set `refine.confidence` to `ratio`",
    score: ScoreKind::PaperSad,
    resolution_m: (0.008, 0.0125),
    query_m: [(2.0, 4.0), (1.5, 3.0)],
};

impl Ground {
    /// The ground of a map's own calibration: the very settings it was made with.
    fn of(c: &GateCalibration) -> Ground {
        let exactly = |v: f64| (v - 1e-9, v + 1e-9);
        Ground {
            whose: "the map's gate was calibrated",
            remedy: "calibrate the map again with these parameters (`timtam calibrate`) or set `refine.confidence` to `ratio`",
            score: c.score,
            resolution_m: exactly(c.resolution_m),
            query_m: c.query_size_m.map(exactly),
        }
    }

    /// The first parameter of `params` outside the ground, named.
    fn check(&self, params: &Params) -> Result<(), FieldError> {
        let r = &params.refine;
        let refuse = |key: &str, what: String| {
            Err(FieldError {
                key: key.into(),
                message: format!("{} for {what}: {}", self.whose, self.remedy),
            })
        };
        if r.score != self.score {
            return refuse("refine.score", format!("`{}`", self.score));
        }
        let (lo, hi) = self.resolution_m;
        if !(lo..=hi).contains(&params.mosaic.resolution_m) {
            return refuse(
                "mosaic.resolution_m",
                format!("{} m a pixel", range_text(lo, hi)),
            );
        }
        let size = [r.query_width_m, r.query_height_m];
        for ((key, value), (lo, hi)) in ["refine.query_width_m", "refine.query_height_m"]
            .into_iter()
            .zip(size)
            .zip(self.query_m)
        {
            if !(lo..=hi).contains(&value) {
                let [(wl, wh), (hl, hh)] = self.query_m;
                return refuse(
                    key,
                    format!(
                        "query footprints of {} m × {} m",
                        range_text(wl, wh),
                        range_text(hl, hh)
                    ),
                );
            }
        }
        Ok(())
    }
}

/// `lo–hi`, or the one value a range of a nanometre's width stands for.
fn range_text(lo: f64, hi: f64) -> String {
    if hi - lo < 1e-8 {
        format!("{}", (0.5 * (lo + hi) * 1e6).round() / 1e6)
    } else {
        format!("{lo}–{hi}")
    }
}

/// Mean squared difference between predicted probabilities and outcomes.
pub fn brier(predicted: &[f64], successes: &[bool]) -> f64 {
    weighted_brier(predicted, successes, &vec![1.0; predicted.len()])
}

/// [`brier`] with a weight per outcome.
pub fn weighted_brier(predicted: &[f64], successes: &[bool], weights: &[f64]) -> f64 {
    let (sum, total) = predicted
        .iter()
        .zip(successes)
        .zip(weights)
        .fold((0.0, 0.0), |(sum, total), ((p, &ok), w)| {
            (sum + w * (p - f64::from(u8::from(ok))).powi(2), total + w)
        });
    if total > 0.0 { sum / total } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Samples drawn from `truth` over inputs spread around the shipped model's range.
    fn samples_of(truth: &ConfidenceModel, n: usize, seed: u64) -> Vec<([f64; INPUTS], bool, f64)> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| {
                let x = [
                    rng.range(0.0, 0.3),
                    rng.range(0.0, 3.0),
                    rng.range(0.0, 3.0),
                    rng.range(0.0, 0.4),
                    rng.range(0.5, 1.0),
                    rng.range(0.0, 3.0),
                    rng.range(6.0, 10.0),
                ];
                let ok = rng.uniform() < truth.probability(&x);
                (x, ok, 1.0)
            })
            .collect()
    }

    #[test]
    fn the_fit_recovers_a_model_from_its_samples_and_keeps_the_prior_without_data() {
        let truth = ConfidenceModel {
            weights: [30.0, 1.0, 0.0, 10.0, 2.0, 0.5, -1.0],
            bias: 2.0,
        };
        let samples = samples_of(&truth, 4000, 3);
        let fitted = ConfidenceModel::fit(&samples, &ConfidenceModel::SHIPPED, 1e-3).unwrap();
        let p_true: Vec<f64> = samples.iter().map(|(x, ..)| truth.probability(x)).collect();
        let p_fit: Vec<f64> = samples
            .iter()
            .map(|(x, ..)| fitted.probability(x))
            .collect();
        let worst = p_true
            .iter()
            .zip(&p_fit)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.15, "the fit is {worst} off the truth somewhere");
        let ok: Vec<bool> = samples.iter().map(|s| s.1).collect();
        let shipped: Vec<f64> = samples
            .iter()
            .map(|(x, ..)| ConfidenceModel::SHIPPED.probability(x))
            .collect();
        assert!(brier(&p_fit, &ok) < brier(&shipped, &ok));
        // A handful of samples with a strong prior: the prior stands, nearly.
        let few = &samples[..5];
        let held = ConfidenceModel::fit(few, &ConfidenceModel::SHIPPED, 1e4).unwrap();
        assert!((held.bias - ConfidenceModel::SHIPPED.bias).abs() < 0.01);
        assert!(ConfidenceModel::fit(&[], &ConfidenceModel::SHIPPED, 1.0).is_none());
    }

    #[test]
    fn a_sample_of_weight_two_counts_as_two_samples() {
        let truth = ConfidenceModel {
            weights: [20.0, 0.5, 0.0, 5.0, 1.0, 0.2, -0.5],
            bias: 1.0,
        };
        let samples = samples_of(&truth, 300, 9);
        let mut doubled = samples.clone();
        doubled.extend(samples[..100].iter().cloned());
        let mut weighted = samples.clone();
        for s in &mut weighted[..100] {
            s.2 = 2.0;
        }
        let a = ConfidenceModel::fit(&doubled, &ConfidenceModel::SHIPPED, 1.0).unwrap();
        let b = ConfidenceModel::fit(&weighted, &ConfidenceModel::SHIPPED, 1.0).unwrap();
        for (x, y) in a.weights.iter().zip(b.weights) {
            assert!((x - y).abs() < 1e-6, "{a:?} against {b:?}");
        }
        assert!((a.bias - b.bias).abs() < 1e-6);
        let outcomes: Vec<bool> = samples.iter().map(|s| s.1).collect();
        let p: Vec<f64> = samples.iter().map(|s| a.probability(&s.0)).collect();
        assert!((weighted_brier(&p, &outcomes, &[1.0; 300]) - brier(&p, &outcomes)).abs() < 1e-15);
    }

    #[test]
    fn the_check_refuses_what_the_model_was_not_calibrated_for_and_names_the_key() {
        let mut p = Params::default();
        assert_eq!(p.refine.confidence, ConfidenceKind::Calibrated);
        assert!(check(&p, None).is_ok());
        p.refine.score = ScoreKind::Zncc;
        assert_eq!(check(&p, None).unwrap_err().key, "refine.score");
        p.refine.confidence = ConfidenceKind::Ratio;
        assert!(check(&p, None).is_ok(), "the ratio needs no calibration");
        let mut p = Params::default();
        p.mosaic.resolution_m = 0.02;
        assert_eq!(check(&p, None).unwrap_err().key, "mosaic.resolution_m");
        let calibration = GateCalibration {
            source: GateSource::Fitted,
            model: ConfidenceModel::SHIPPED,
            score: ScoreKind::PaperSad,
            resolution_m: 0.02,
            query_size_m: [3.0, 2.0],
            threshold: 0.9,
            held_out_frames: 0,
            pseudo_queries: 0,
            successes: 0,
            applied: 0,
            applied_wrong: 0,
            shipped_applied: 0,
            shipped_applied_wrong: 0,
            close_fits_applied: None,
            reliability: Vec::new(),
            brier: 0.0,
            shipped_brier: 0.0,
            auc: None,
        };
        assert!(check(&p, Some(&calibration)).is_ok(), "the map's own holds");
        p.refine.query_width_m = 2.0;
        assert_eq!(
            check(&p, Some(&calibration)).unwrap_err().key,
            "refine.query_width_m"
        );
    }
}
