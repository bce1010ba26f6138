//! How sure a refinement is of its best fit. `ratio` is the spec's baseline (`1 -
//! best/alt` on the coarse surface); `calibrated` reads what separates right from wrong
//! fits on self-similar ceilings from the search ([`FitFeatures`]) and turns it into the
//! probability that the fit is within 10 cm of the truth, by a logistic model fitted on
//! rendered photographs (`scripts/calibrate_confidence.py`) or on the map itself
//! ([`crate::gate`]).

use super::search::Cell;
use crate::gate::{ConfidenceModel, INPUTS};

/// What the search saw of its best fit, all dimensionless.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitFeatures {
    /// The `ratio` confidence: `1 - best/alt` on the coarse surface.
    pub ratio: f64,
    /// The coarse surface's runner-up (further than `exclusion_m`) above the best, in
    /// the surface's spread (its interquartile range / 1.349): the margin against noise.
    pub margin_sigmas: f64,
    /// The surface's median above the best, in the same spread: how deep the peak is
    /// against its sidelobes.
    pub depth_sigmas: f64,
    /// `1 - best/rival` at full resolution, the rival the best basin further than
    /// `exclusion_m` followed down the pyramid (0 where none was).
    pub full_margin: f64,
    /// Fraction of the query's valid pixels over valid mosaic at the best fit.
    pub overlap: f64,
    /// The score's mean second difference in x and y at the best fit over the best
    /// score: how sharp the minimum is, per pixel².
    pub sharpness: f64,
    /// `ln` of the candidates in the window (coarse cells × headings): the more places
    /// searched, the likelier one of them looks right by chance.
    #[serde(default)]
    pub search_cells: f64,
}

/// The coarse surface's statistics the features need: `cells` sorted best first.
pub(super) fn surface_spread(cells: &[Cell]) -> Option<(f64, f64)> {
    let n = cells.len();
    if n < 8 {
        return None;
    }
    let at = |q: f64| cells[((n - 1) as f64 * q).round() as usize].0;
    let spread = (at(0.75) - at(0.25)) / 1.349;
    Some((at(0.5), spread))
}

impl FitFeatures {
    /// The features from the coarse surface (`cells`, best first; `alt` its runner-up
    /// score) and the full-resolution best, rival, overlap and curvature.
    pub(super) fn of(
        cells: &[Cell],
        ratio: f64,
        alt: f64,
        full: (f64, Option<f64>),
        overlap: f64,
        curvature: [f64; 3],
        candidates: usize,
    ) -> FitFeatures {
        let best = cells.first().map_or(f64::INFINITY, |c| c.0);
        let (median, spread) = surface_spread(cells).unwrap_or((best, 0.0));
        let in_spread = |v: f64| {
            if spread > 1e-12 && v.is_finite() {
                ((v - best) / spread).max(0.0)
            } else {
                0.0
            }
        };
        let (full_best, rival) = full;
        let full_margin = match rival {
            Some(r) if r.is_finite() && r > 0.0 => (1.0 - full_best / r).max(0.0),
            _ => 0.0,
        };
        let sharpness = if full_best > 1e-9 {
            0.5 * (curvature[0] + curvature[1]) / full_best
        } else {
            0.0
        };
        FitFeatures {
            ratio,
            margin_sigmas: in_spread(alt),
            depth_sigmas: in_spread(median),
            full_margin,
            overlap,
            sharpness,
            search_cells: (candidates.max(1) as f64).ln(),
        }
    }

    /// The model's inputs: the features, the unbounded ones compressed by `ln(1 + x)`.
    pub fn inputs(&self) -> [f64; INPUTS] {
        let l = |x: f64| x.max(0.0).ln_1p();
        [
            self.ratio,
            l(self.margin_sigmas),
            l(self.depth_sigmas),
            self.full_margin,
            self.overlap,
            l(100.0 * self.sharpness),
            self.search_cells,
        ]
    }

    /// The probability that the fit is within 10 cm of the truth by the model fitted
    /// on rendered photographs ([`ConfidenceModel::SHIPPED`]).
    pub fn calibrated(&self) -> f64 {
        self.calibrated_by(&ConfidenceModel::SHIPPED)
    }

    /// The same by `model`; 0 for a fit with no evidence ([`FitFeatures::has_evidence`]),
    /// whatever the model's prior would say.
    pub fn calibrated_by(&self, model: &ConfidenceModel) -> f64 {
        if self.has_evidence() {
            model.probability(&self.inputs())
        } else {
            0.0
        }
    }

    /// Whether the fit's basin stands out at either level: where it does at neither (the
    /// runner-up scores as well as the best, on the coarse surface and at full
    /// resolution) there is no evidence for it, and every model gives it 0.
    pub fn has_evidence(&self) -> bool {
        self.ratio > 1e-9 || self.full_margin > 1e-9
    }
}
