//! Every scan of a survey localised over the pose graph (`timtam rssi`): per-scan
//! reports, the summary (availability, top-k hits, errors) and the JSON report.

use super::{ScanLikelihood, WifiError, WifiScene, dist3};
use crate::params::WifiParams;
use crate::survey::{PoseGraph, SurveyData};
use std::collections::BTreeMap;

/// One scan's entry in a report: the likelihood plus its evaluation against ground truth.
#[derive(Clone, Debug)]
pub struct ScanReport {
    pub likelihood: ScanLikelihood,
    pub gt: Option<[f64; 3]>,
    /// The node nearest the scan's ground truth.
    pub gt_node: Option<usize>,
    /// Rank (0 = best) of `gt_node` among the candidates, if it is one.
    pub gt_rank: Option<usize>,
    /// Distance (3-D) from the best node to the ground truth.
    pub error_m: Option<f64>,
}

/// The summary `timtam rssi` reports.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RssiSummary {
    pub scans: usize,
    /// Scans that gave a best node.
    pub available: usize,
    /// `available / scans` ("none" without scans).
    #[serde(serialize_with = "crate::evaluate::or_none")]
    pub availability: Option<f64>,
    /// Available scans with ground truth.
    pub evaluated: usize,
    /// Fraction of evaluated scans whose best node is the node nearest the truth.
    #[serde(serialize_with = "crate::evaluate::or_none")]
    pub top1: Option<f64>,
    /// Fraction of evaluated scans whose three most likely nodes hold it.
    #[serde(serialize_with = "crate::evaluate::or_none")]
    pub top3: Option<f64>,
    /// Median distance from the best node to the truth, metres ("none" without truth).
    #[serde(serialize_with = "crate::evaluate::or_none")]
    pub median_error_m: Option<f64>,
    /// Readings of unknown BSSIDs, and how many distinct ones.
    pub unknown_readings: usize,
    pub unknown_bssids: BTreeMap<String, usize>,
}

impl RssiSummary {
    /// The summary in one line for people, "none" where a figure has no values.
    pub fn describe(&self) -> String {
        use crate::evaluate::or_none_text;
        let pct = |v: Option<f64>| or_none_text(v, |v| format!("{:.1}%", 100.0 * v));
        format!(
            "{} scans: availability {} ({} available), top-1 {}, top-3 {}, median error {}",
            self.scans,
            pct(self.availability),
            self.available,
            pct(self.top1),
            pct(self.top3),
            or_none_text(self.median_error_m, |e| format!("{e:.2} m")),
        )
    }
}

/// Every scan of a survey localised, with its summary.
#[derive(Clone, Debug)]
pub struct RssiReport {
    pub scans: Vec<ScanReport>,
    pub summary: RssiSummary,
    pub warnings: Vec<String>,
}

/// Localises every scan of a survey on its pose graph.
pub fn localise_survey(survey: &SurveyData, params: &WifiParams) -> Result<RssiReport, WifiError> {
    let graph = survey.graph.as_ref().ok_or(WifiError::NoGraph)?;
    if graph.nodes.is_empty() {
        return Err(WifiError::EmptyGraph);
    }
    let scene = WifiScene::new(graph, &survey.access_points, &survey.galleries, params);
    let mut warnings = scene.warnings();
    if survey.access_points.is_empty() {
        warnings.push("the survey lists no access points: every scan fails".into());
    }
    let scans: Vec<ScanReport> = survey
        .scans
        .iter()
        .map(|scan| {
            let likelihood = scene.localise(scan);
            let gt_node = scan.gt.and_then(|g| scene.nearest_node(g));
            let gt_rank = gt_node.and_then(|g| likelihood.ranked().iter().position(|&i| i == g));
            let error_m = match (likelihood.best_node, scan.gt) {
                (Some(b), Some(g)) => Some(dist3(graph.nodes[b].position, g)),
                _ => None,
            };
            ScanReport {
                likelihood,
                gt: scan.gt,
                gt_node,
                gt_rank,
                error_m,
            }
        })
        .collect();
    let summary = summarise(&scans);
    Ok(RssiReport {
        scans,
        summary,
        warnings,
    })
}

fn summarise(scans: &[ScanReport]) -> RssiSummary {
    let available = scans.iter().filter(|s| s.likelihood.available()).count();
    let evaluated: Vec<&ScanReport> = scans
        .iter()
        .filter(|s| s.likelihood.available() && s.gt_node.is_some())
        .collect();
    let frac = crate::evaluate::fraction;
    let top = |k: usize| {
        frac(
            evaluated
                .iter()
                .filter(|s| s.gt_rank.is_some_and(|r| r < k))
                .count(),
            evaluated.len(),
        )
    };
    let mut errors: Vec<f64> = evaluated.iter().filter_map(|s| s.error_m).collect();
    errors.sort_by(f64::total_cmp);
    let median_error_m = (!errors.is_empty()).then(|| {
        let n = errors.len();
        if n % 2 == 1 {
            errors[n / 2]
        } else {
            (errors[n / 2 - 1] + errors[n / 2]) / 2.0
        }
    });
    let mut unknown_bssids: BTreeMap<String, usize> = BTreeMap::new();
    for s in scans {
        for b in &s.likelihood.unknown_bssids {
            *unknown_bssids.entry(b.clone()).or_default() += 1;
        }
    }
    RssiSummary {
        scans: scans.len(),
        available,
        availability: frac(available, scans.len()),
        evaluated: evaluated.len(),
        top1: top(1),
        top3: top(3),
        median_error_m,
        unknown_readings: unknown_bssids.values().sum(),
        unknown_bssids,
    }
}

/// The `timtam-rssi/1` document.
pub fn report_json(
    report: &RssiReport,
    graph: &PoseGraph,
    params: &WifiParams,
) -> serde_json::Value {
    use serde_json::{Map, Value, json};
    let id = |i: Option<usize>| -> Value {
        i.and_then(|i| graph.nodes.get(i))
            .map(|n| Value::String(n.node_id.clone()))
            .unwrap_or(Value::Null)
    };
    let per_node = |values: &[Option<f64>]| -> Value {
        let mut m = Map::new();
        for (node, v) in graph.nodes.iter().zip(values) {
            m.insert(
                node.node_id.clone(),
                v.map(Value::from).unwrap_or(Value::Null),
            );
        }
        Value::Object(m)
    };
    let scans: Vec<Value> = report
        .scans
        .iter()
        .map(|s| {
            let l = &s.likelihood;
            json!({
                "time_s": l.time_s,
                "known_aps": l.known_aps,
                "unknown_aps": l.unknown_bssids.len(),
                "unknown_bssids": l.unknown_bssids,
                "available": l.available(),
                "failure": l.failure,
                "strongest_ap": l.strongest_ap,
                "best_node": id(l.best_node),
                "gt_node": id(s.gt_node),
                "gt_rank": s.gt_rank,
                "error_m": s.error_m,
                "candidates": l.candidates,
                "log_likelihood": per_node(&l.log_likelihood),
                "probability": per_node(&l.probability),
            })
        })
        .collect();
    json!({
        "format": "timtam-rssi/1",
        "model": params,
        "summary": report.summary,
        "warnings": report.warnings,
        "scans": scans,
    })
}
