//! The path-loss model's least-squares fit (`timtam rssi-fit`): one global model and one
//! per access point from the readings of scans with known positions.

use super::{WifiError, dist3, log_distance};
use crate::params::WifiParams;
use crate::survey::{AccessPoint, Scan};
use std::collections::{BTreeMap, HashMap};

/// A fitted model with its residual spread.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FittedModel {
    pub rssi_d0_dbm: f64,
    pub eta: f64,
    /// Residual standard deviation (n − 2 degrees of freedom), dB.
    pub sigma_db: f64,
    pub readings: usize,
}

/// One AP's fit; `fitted` is false where its readings could not determine a model of
/// its own (too few, or all at about the same distance), and the global model stands.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ApFit {
    pub bssid: String,
    pub fitted: bool,
    pub rssi_d0_dbm: f64,
    pub eta: f64,
    pub sigma_db: f64,
    pub readings: usize,
}

/// What `timtam rssi-fit` reports.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PathLossFit {
    pub global: FittedModel,
    pub per_ap: Vec<ApFit>,
    /// Scans with a known receiver position.
    pub scans_used: usize,
    /// Readings of BSSIDs absent from `access_points.csv`, left out.
    pub unknown_readings: usize,
}

impl PathLossFit {
    /// The fit as parameters: the global model and shadowing, and each AP that could be
    /// fitted on its own in `per_ap`.
    pub fn to_params(&self) -> WifiParams {
        WifiParams {
            rssi_d0_dbm: self.global.rssi_d0_dbm,
            eta: self.global.eta,
            sigma_db: self.global.sigma_db.max(0.1),
            per_ap: self
                .per_ap
                .iter()
                .filter(|a| a.fitted)
                .map(|a| {
                    (
                        a.bssid.clone(),
                        crate::params::ApModel {
                            rssi_d0_dbm: a.rssi_d0_dbm,
                            eta: a.eta,
                        },
                    )
                })
                .collect(),
        }
    }
}

/// Minimum readings for an AP's own fit.
const MIN_AP_READINGS: usize = 8;
/// Minimum spread of `log10(d)` (standard deviation) for a slope to be determined.
const MIN_LOG_SPREAD: f64 = 0.1;

/// Least squares line `rssi = a + b x` with `x = -10 log10(d)`: `(a, b, sigma)`.
fn fit_line(points: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let n = points.len();
    if n < 3 {
        return None;
    }
    let nf = n as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / nf;
    let my = points.iter().map(|p| p.1).sum::<f64>() / nf;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    // x is -10 log10(d): its spread in log10 units is sqrt(sxx / n) / 10.
    if (sxx / nf).sqrt() / 10.0 < MIN_LOG_SPREAD {
        return None;
    }
    let b = sxy / sxx;
    let a = my - b * mx;
    let ssr: f64 = points.iter().map(|p| (p.1 - a - b * p.0).powi(2)).sum();
    let sigma = (ssr / (nf - 2.0)).sqrt();
    (a.is_finite() && b.is_finite() && sigma.is_finite()).then_some((a, b, sigma))
}

/// Fits `rssi_d0` and `eta`, globally and per AP, from the scans whose receiver
/// position is known. The fitted `sigma_db` is the residual spread.
pub fn fit_path_loss(
    access_points: &[AccessPoint],
    scans: &[Scan],
) -> Result<PathLossFit, WifiError> {
    let index: HashMap<&str, &AccessPoint> = access_points
        .iter()
        .map(|a| (a.bssid.as_str(), a))
        .collect();
    let mut all = Vec::new();
    let mut by_ap: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    let mut scans_used = 0;
    let mut unknown_readings = 0;
    for scan in scans {
        let Some(gt) = scan.gt else { continue };
        scans_used += 1;
        for r in &scan.readings {
            let Some(ap) = index.get(r.bssid.as_str()) else {
                unknown_readings += 1;
                continue;
            };
            let x = -10.0 * log_distance(dist3(gt, ap.position));
            all.push((x, r.rssi_dbm));
            by_ap
                .entry(ap.bssid.as_str())
                .or_default()
                .push((x, r.rssi_dbm));
        }
    }
    if all.is_empty() {
        return Err(WifiError::NoPositionedReadings);
    }
    let (a, b, sigma) = fit_line(&all).ok_or(WifiError::Degenerate(all.len()))?;
    let global = FittedModel {
        rssi_d0_dbm: a,
        eta: b,
        sigma_db: sigma,
        readings: all.len(),
    };
    let per_ap = access_points
        .iter()
        .map(|ap| {
            let points = by_ap
                .get(ap.bssid.as_str())
                .map(Vec::as_slice)
                .unwrap_or(&[]);
            let own = (points.len() >= MIN_AP_READINGS)
                .then(|| fit_line(points))
                .flatten()
                .filter(|&(_, eta, _)| eta > 0.0 && eta <= 10.0);
            match own {
                Some((a, b, s)) => ApFit {
                    bssid: ap.bssid.clone(),
                    fitted: true,
                    rssi_d0_dbm: a,
                    eta: b,
                    sigma_db: s,
                    readings: points.len(),
                },
                None => ApFit {
                    bssid: ap.bssid.clone(),
                    fitted: false,
                    rssi_d0_dbm: a,
                    eta: b,
                    sigma_db: sigma,
                    readings: points.len(),
                },
            }
        })
        .collect();
    Ok(PathLossFit {
        global,
        per_ap,
        scans_used,
        unknown_readings,
    })
}
