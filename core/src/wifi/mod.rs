//! Wi-Fi coarse localisation on the pose graph (spec §4.6, the second paper): the
//! log-distance path-loss model, its least-squares fit from scans with known positions,
//! and per-scan node likelihoods under the gallery and wall constraints.
//!
//! Everything here is deterministic and NaN-free on any finite input: distances below
//! `d0` are taken as `d0`, zero wall normals fall back to the vertical test, and scans
//! without a known AP are reported as failures rather than guessed.

mod coarse;
mod fit;
mod report;

pub use coarse::{WifiCoarse, WifiCoarseMiss, WifiCoarseOptions, query_coarse_poses};
pub use fit::{ApFit, FittedModel, PathLossFit, fit_path_loss};
pub use report::{RssiReport, RssiSummary, ScanReport, localise_survey, report_json};

use crate::params::WifiParams;
use crate::survey::{AccessPoint, Gallery, PoseGraph, Scan};
use std::collections::HashMap;

/// Reference distance of the model, metres.
pub const D0_M: f64 = 1.0;

/// `rssi(d) = rssi_d0 - 10 eta log10(d / d0)`, with `d` taken as `d0` where shorter.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PathLoss {
    pub rssi_d0_dbm: f64,
    pub eta: f64,
}

impl PathLoss {
    pub fn rssi_at(&self, distance_m: f64) -> f64 {
        self.rssi_d0_dbm - 10.0 * self.eta * log_distance(distance_m)
    }
}

/// `log10(d / d0)` with `d` clamped to `d0` (so a node at the AP is at `d0`).
fn log_distance(distance_m: f64) -> f64 {
    if distance_m.is_finite() && distance_m > D0_M {
        (distance_m / D0_M).log10()
    } else {
        0.0
    }
}

/// The model in force: global values, per-AP overrides, shadowing.
#[derive(Clone, Debug, PartialEq)]
pub struct WifiModel {
    pub global: PathLoss,
    pub per_ap: HashMap<String, PathLoss>,
    pub sigma_db: f64,
}

impl WifiModel {
    /// The parameters' global model, overridden per AP by `access_points.csv`'s columns
    /// and then by the parameters' `per_ap` entries.
    pub fn new(params: &WifiParams, access_points: &[AccessPoint]) -> WifiModel {
        let global = PathLoss {
            rssi_d0_dbm: params.rssi_d0_dbm,
            eta: params.eta,
        };
        let mut per_ap = HashMap::new();
        for ap in access_points {
            if ap.rssi_d0_dbm.is_some() || ap.eta.is_some() {
                per_ap.insert(
                    ap.bssid.clone(),
                    PathLoss {
                        rssi_d0_dbm: ap.rssi_d0_dbm.unwrap_or(global.rssi_d0_dbm),
                        eta: ap.eta.unwrap_or(global.eta),
                    },
                );
            }
        }
        for (bssid, m) in &params.per_ap {
            per_ap.insert(
                bssid.to_ascii_lowercase(),
                PathLoss {
                    rssi_d0_dbm: m.rssi_d0_dbm,
                    eta: m.eta,
                },
            );
        }
        WifiModel {
            global,
            per_ap,
            sigma_db: params.sigma_db,
        }
    }

    pub fn for_ap(&self, bssid: &str) -> PathLoss {
        self.per_ap.get(bssid).copied().unwrap_or(self.global)
    }
}

/// Why a fit or a localisation could not run at all.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WifiError {
    #[error(
        "no RSSI reading of a known access point has a known receiver position (rssi.csv needs gt_x, gt_y, gt_z)"
    )]
    NoPositionedReadings,
    #[error(
        "the positioned readings span too little distance to fit a path-loss exponent ({0} readings)"
    )]
    Degenerate(usize),
    #[error("the survey has no pose graph (nodes.csv or graph.g2o)")]
    NoGraph,
    #[error("the pose graph has no nodes")]
    EmptyGraph,
}

/// Euclidean distance between two 3-D points.
pub fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// One scan's localisation over the graph's nodes.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanLikelihood {
    pub time_s: f64,
    /// Known APs heard.
    pub known_aps: usize,
    /// BSSIDs heard that `access_points.csv` does not list.
    pub unknown_bssids: Vec<String>,
    /// The strongest known AP, whose gallery and wall constrain the nodes.
    pub strongest_ap: Option<String>,
    /// Per node: the log-likelihood, `None` where excluded.
    pub log_likelihood: Vec<Option<f64>>,
    /// Per node: normalised probability over the candidates, `None` where excluded.
    pub probability: Vec<Option<f64>>,
    /// Nodes not excluded.
    pub candidates: usize,
    /// The most likely node.
    pub best_node: Option<usize>,
    /// Why this scan gives no position.
    pub failure: Option<String>,
}

impl ScanLikelihood {
    pub fn available(&self) -> bool {
        self.best_node.is_some()
    }

    /// Candidate nodes, most likely first.
    pub fn ranked(&self) -> Vec<usize> {
        let mut nodes: Vec<usize> = (0..self.log_likelihood.len())
            .filter(|&i| self.log_likelihood[i].is_some())
            .collect();
        nodes.sort_by(|&a, &b| {
            let (la, lb) = (
                self.log_likelihood[a].unwrap_or(f64::NEG_INFINITY),
                self.log_likelihood[b].unwrap_or(f64::NEG_INFINITY),
            );
            lb.total_cmp(&la).then(a.cmp(&b))
        });
        nodes
    }

    /// Probability-weighted position over the `k` most likely nodes.
    pub fn weighted_position(&self, graph: &PoseGraph, k: usize) -> Option<[f64; 3]> {
        let top: Vec<usize> = self.ranked().into_iter().take(k.max(1)).collect();
        let weight = |i: usize| self.probability[i].unwrap_or(0.0);
        let total: f64 = top.iter().map(|&i| weight(i)).sum();
        if top.is_empty() || total <= 0.0 || !total.is_finite() {
            return None;
        }
        let mut p = [0.0; 3];
        for &i in &top {
            let node = graph.nodes.get(i)?;
            for (acc, v) in p.iter_mut().zip(node.position) {
                *acc += v * weight(i) / total;
            }
        }
        Some(p)
    }
}

/// The access points, galleries and graph a scan is localised against.
pub struct WifiScene<'a> {
    pub graph: &'a PoseGraph,
    pub access_points: HashMap<&'a str, &'a AccessPoint>,
    pub galleries: HashMap<&'a str, &'a Gallery>,
    pub model: WifiModel,
}

impl<'a> WifiScene<'a> {
    pub fn new(
        graph: &'a PoseGraph,
        access_points: &'a [AccessPoint],
        galleries: &'a [Gallery],
        params: &WifiParams,
    ) -> WifiScene<'a> {
        WifiScene {
            graph,
            access_points: access_points
                .iter()
                .map(|a| (a.bssid.as_str(), a))
                .collect(),
            galleries: galleries.iter().map(|g| (g.gallery.as_str(), g)).collect(),
            model: WifiModel::new(params, access_points),
        }
    }

    /// Whether `node` is a candidate under `ap`'s constraints: inside its gallery's
    /// vertical bounds and in front of its wall within the gallery width. An AP with a
    /// zero-length normal gets only the vertical test; one whose gallery is not listed
    /// gets only the half-plane test.
    pub fn admits(&self, ap: &AccessPoint, node_position: [f64; 3]) -> bool {
        let gallery = self.galleries.get(ap.gallery.as_str());
        if let Some(g) = gallery
            && !(g.z_min..=g.z_max).contains(&node_position[2])
        {
            return false;
        }
        let n_len = ap.normal[0].hypot(ap.normal[1]);
        if !(n_len.is_finite() && n_len > 1e-9) {
            return true;
        }
        let along_normal = ((node_position[0] - ap.position[0]) * ap.normal[0]
            + (node_position[1] - ap.position[1]) * ap.normal[1])
            / n_len;
        let width = gallery.map(|g| g.width_m).unwrap_or(f64::INFINITY);
        (0.0..=width).contains(&along_normal)
    }

    /// Localises one scan over every node.
    pub fn localise(&self, scan: &Scan) -> ScanLikelihood {
        let nodes = &self.graph.nodes;
        let mut out = ScanLikelihood {
            time_s: scan.time_s,
            known_aps: 0,
            unknown_bssids: Vec::new(),
            strongest_ap: None,
            log_likelihood: vec![None; nodes.len()],
            probability: vec![None; nodes.len()],
            candidates: 0,
            best_node: None,
            failure: None,
        };
        let mut heard: Vec<(&AccessPoint, f64)> = Vec::new();
        for r in &scan.readings {
            match self.access_points.get(r.bssid.as_str()) {
                Some(ap) if r.rssi_dbm.is_finite() => heard.push((ap, r.rssi_dbm)),
                Some(_) => {}
                None => out.unknown_bssids.push(r.bssid.clone()),
            }
        }
        out.known_aps = heard.len();
        if scan.readings.is_empty() {
            out.failure = Some("empty scan".into());
            return out;
        }
        let Some(&(strongest, _)) = heard
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.bssid.cmp(&a.0.bssid)))
        else {
            out.failure = Some("no known access point heard".into());
            return out;
        };
        out.strongest_ap = Some(strongest.bssid.clone());
        let two_sigma2 = 2.0 * self.model.sigma_db * self.model.sigma_db;
        for (i, node) in nodes.iter().enumerate() {
            if !self.admits(strongest, node.position) {
                continue;
            }
            let ll: f64 = heard
                .iter()
                .map(|&(ap, rssi)| {
                    let modelled = self
                        .model
                        .for_ap(&ap.bssid)
                        .rssi_at(dist3(node.position, ap.position));
                    -(rssi - modelled).powi(2) / two_sigma2
                })
                .sum();
            out.log_likelihood[i] = Some(ll);
        }
        out.candidates = out.log_likelihood.iter().flatten().count();
        let Some(best) = out.ranked().first().copied() else {
            out.failure = Some(format!(
                "every node is excluded by {}'s gallery and wall",
                strongest.bssid
            ));
            return out;
        };
        let max = out.log_likelihood[best].unwrap_or(0.0);
        let total: f64 = out
            .log_likelihood
            .iter()
            .flatten()
            .map(|ll| (ll - max).exp())
            .sum();
        for (p, ll) in out.probability.iter_mut().zip(&out.log_likelihood) {
            *p = ll.map(|ll| (ll - max).exp() / total);
        }
        out.best_node = Some(best);
        out
    }

    /// The node nearest (3-D) a position.
    pub fn nearest_node(&self, position: [f64; 3]) -> Option<usize> {
        (0..self.graph.nodes.len()).min_by(|&a, &b| {
            dist3(self.graph.nodes[a].position, position)
                .total_cmp(&dist3(self.graph.nodes[b].position, position))
        })
    }

    /// What is wrong with the inputs but does not stop localisation.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut aps: Vec<&&AccessPoint> = self.access_points.values().collect();
        aps.sort_by(|a, b| a.bssid.cmp(&b.bssid));
        for ap in aps {
            if !self.galleries.contains_key(ap.gallery.as_str()) {
                out.push(format!(
                    "access point {}: gallery `{}` has no row in galleries.csv, so no vertical or width bound is applied",
                    ap.bssid, ap.gallery
                ));
            }
            if ap.normal[0].hypot(ap.normal[1]) <= 1e-9 {
                out.push(format!(
                    "access point {} has a zero-length wall normal: only the vertical bound is applied",
                    ap.bssid
                ));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::survey::{Node, RssiReading};

    fn ap(bssid: &str, position: [f64; 3], normal: [f64; 2], gallery: &str) -> AccessPoint {
        AccessPoint {
            bssid: bssid.into(),
            position,
            normal,
            gallery: gallery.into(),
            rssi_d0_dbm: None,
            eta: None,
        }
    }

    fn node(id: &str, position: [f64; 3], gallery: &str) -> Node {
        Node {
            node_id: id.into(),
            position,
            gallery: Some(gallery.into()),
        }
    }

    fn scan(readings: &[(&str, f64)]) -> Scan {
        Scan {
            time_s: 1.0,
            readings: readings
                .iter()
                .map(|&(b, r)| RssiReading {
                    bssid: b.into(),
                    rssi_dbm: r,
                })
                .collect(),
            gt: None,
        }
    }

    fn gallery(name: &str, z_min: f64, z_max: f64, width_m: f64) -> Gallery {
        Gallery {
            gallery: name.into(),
            z_min,
            z_max,
            width_m,
        }
    }

    fn params() -> WifiParams {
        WifiParams {
            rssi_d0_dbm: -40.0,
            eta: 2.0,
            sigma_db: 4.0,
            per_ap: Default::default(),
        }
    }

    #[test]
    fn three_nodes_two_aps_match_hand_computed_values() {
        // A gallery along +x, 6 m wide, y from 0 (south wall) to 6 (north wall).
        let graph = PoseGraph {
            nodes: vec![
                node("n0", [0.0, 3.0, 1.5], "g"),
                node("n1", [10.0, 3.0, 1.5], "g"),
                node("n2", [20.0, 3.0, 1.5], "g"),
            ],
            edges: vec![(0, 1), (1, 2)],
        };
        let aps = vec![
            ap("a", [0.0, 0.0, 1.5], [0.0, 1.0], "g"),
            ap("b", [20.0, 6.0, 1.5], [0.0, -1.0], "g"),
        ];
        let galleries = vec![gallery("g", 0.0, 4.0, 6.0)];
        let scene = WifiScene::new(&graph, &aps, &galleries, &params());
        let out = scene.localise(&scan(&[("a", -55.0), ("b", -70.0)]));
        // Hand computation: d(n, a) and d(n, b), model -40 - 20 log10(d), sigma 4.
        let model = |d: f64| -40.0 - 20.0 * f64::log10(d);
        let expect =
            |da: f64, db: f64| -((-55.0 - model(da)).powi(2) + (-70.0 - model(db)).powi(2)) / 32.0;
        let e = [
            expect(3.0, (400.0f64 + 9.0).sqrt()),
            expect((100.0f64 + 9.0).sqrt(), (100.0f64 + 9.0).sqrt()),
            expect((400.0f64 + 9.0).sqrt(), 3.0),
        ];
        // By hand: model(3) = -49.542 (residual -5.458), model(√409 = 20.224) = -66.118
        // (residual -3.882): -(29.79 + 15.07) / 32 = -1.4019.
        assert!((e[0] - -1.401_9).abs() < 1e-4, "{}", e[0]);
        for (got, want) in out.log_likelihood.iter().zip(e) {
            let got = got.expect("candidate");
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        let total: f64 = e.iter().map(|v| v.exp()).sum();
        for (p, want) in out.probability.iter().zip(e) {
            assert!((p.expect("candidate") - want.exp() / total).abs() < 1e-12);
        }
        assert_eq!(out.best_node, Some(0));
        assert_eq!(out.strongest_ap.as_deref(), Some("a"));
        assert_eq!(out.candidates, 3);
        assert_eq!(out.ranked(), vec![0, 1, 2]);
    }

    fn one_ap_scene_result(node_position: [f64; 3], normal: [f64; 2]) -> ScanLikelihood {
        let graph = PoseGraph {
            nodes: vec![
                node("inside", [5.0, 3.0, 1.5], "g"),
                node("probe", node_position, "g"),
            ],
            edges: vec![],
        };
        let aps = vec![ap("a", [5.0, 0.0, 2.0], normal, "g")];
        let galleries = vec![gallery("g", 0.0, 4.0, 6.0)];
        let scene = WifiScene::new(&graph, &aps, &galleries, &params());
        scene.localise(&scan(&[("a", -50.0)]))
    }

    #[test]
    fn a_node_on_another_level_is_excluded() {
        let out = one_ap_scene_result([5.0, 3.0, -18.5], [0.0, 1.0]);
        assert!(out.log_likelihood[0].is_some());
        assert_eq!(out.log_likelihood[1], None);
        assert_eq!(out.probability[1], None);
        assert_eq!(out.candidates, 1);
        assert_eq!(out.probability[0], Some(1.0));
    }

    #[test]
    fn a_node_behind_the_wall_is_excluded() {
        let out = one_ap_scene_result([5.0, -0.5, 1.5], [0.0, 1.0]);
        assert_eq!(out.log_likelihood[1], None);
        // The same node with the wall facing the other way is a candidate.
        let flipped = one_ap_scene_result([5.0, -0.5, 1.5], [0.0, -1.0]);
        assert!(flipped.log_likelihood[1].is_some());
    }

    #[test]
    fn a_node_beyond_the_gallery_width_is_excluded() {
        let out = one_ap_scene_result([5.0, 6.5, 1.5], [0.0, 1.0]);
        assert_eq!(out.log_likelihood[1], None);
        let edge = one_ap_scene_result([5.0, 6.0, 1.5], [0.0, 1.0]);
        assert!(
            edge.log_likelihood[1].is_some(),
            "the far wall itself is inside"
        );
    }

    #[test]
    fn the_normal_need_not_be_unit_length() {
        let out = one_ap_scene_result([5.0, 6.5, 1.5], [0.0, 10.0]);
        assert_eq!(out.log_likelihood[1], None);
    }

    #[test]
    fn a_zero_normal_keeps_only_the_vertical_test() {
        let behind = one_ap_scene_result([5.0, -3.0, 1.5], [0.0, 0.0]);
        assert!(behind.log_likelihood[1].is_some());
        let below = one_ap_scene_result([5.0, 3.0, -18.5], [0.0, 0.0]);
        assert_eq!(below.log_likelihood[1], None);
        let graph = PoseGraph::default();
        let aps = vec![ap("a", [0.0; 3], [0.0, 0.0], "g")];
        let galleries = vec![gallery("g", 0.0, 4.0, 6.0)];
        let warnings = WifiScene::new(&graph, &aps, &galleries, &params()).warnings();
        assert!(
            warnings.iter().any(|w| w.contains("zero-length")),
            "{warnings:?}"
        );
    }

    #[test]
    fn a_node_at_the_ap_is_at_d0() {
        let out = one_ap_scene_result([5.0, 0.0, 2.0], [0.0, 1.0]);
        // rssi -50 vs model(-40 at d0): -(10^2)/32.
        let ll = out.log_likelihood[1].expect("on the wall plane, in front");
        assert!((ll - -100.0 / 32.0).abs() < 1e-12, "{ll}");
        assert!(out.probability.iter().flatten().all(|p| p.is_finite()));
    }

    #[test]
    fn unknown_only_and_empty_scans_are_failures() {
        let graph = PoseGraph {
            nodes: vec![node("n", [0.0, 1.0, 1.0], "g")],
            edges: vec![],
        };
        let aps = vec![ap("a", [0.0; 3], [0.0, 1.0], "g")];
        let scene = WifiScene::new(&graph, &aps, &[], &params());
        let unknown = scene.localise(&scan(&[("x", -60.0), ("y", -70.0)]));
        assert!(!unknown.available());
        assert_eq!(unknown.known_aps, 0);
        assert_eq!(
            unknown.unknown_bssids,
            vec!["x".to_string(), "y".to_string()]
        );
        assert_eq!(
            unknown.failure.as_deref(),
            Some("no known access point heard")
        );
        assert!(unknown.log_likelihood.iter().all(Option::is_none));
        let empty = scene.localise(&scan(&[]));
        assert_eq!(empty.failure.as_deref(), Some("empty scan"));
        assert_eq!(empty.candidates, 0);
    }

    #[test]
    fn all_nodes_excluded_is_a_failure_not_a_nan() {
        let graph = PoseGraph {
            nodes: vec![node("n", [0.0, -5.0, 1.0], "g")],
            edges: vec![],
        };
        let aps = vec![ap("a", [0.0; 3], [0.0, 1.0], "g")];
        let scene = WifiScene::new(&graph, &aps, &[], &params());
        let out = scene.localise(&scan(&[("a", -60.0)]));
        assert!(!out.available());
        assert!(
            out.failure
                .as_deref()
                .is_some_and(|f| f.contains("excluded"))
        );
    }

    #[test]
    fn per_ap_models_take_precedence() {
        let mut aps = vec![ap("a", [0.0; 3], [0.0, 1.0], "g")];
        aps[0].eta = Some(3.0);
        let mut p = params();
        let model = WifiModel::new(&p, &aps);
        assert_eq!(model.for_ap("a").eta, 3.0);
        assert_eq!(model.for_ap("a").rssi_d0_dbm, -40.0);
        assert_eq!(model.for_ap("b").eta, 2.0);
        p.per_ap.insert(
            "A".into(),
            crate::params::ApModel {
                rssi_d0_dbm: -30.0,
                eta: 2.5,
            },
        );
        let model = WifiModel::new(&p, &aps);
        assert_eq!(model.for_ap("a").eta, 2.5);
        assert_eq!(model.for_ap("a").rssi_d0_dbm, -30.0);
    }

    #[test]
    fn the_fit_recovers_a_noiseless_model_globally_and_per_ap() {
        let aps = vec![
            ap("a", [0.0, 0.0, 0.0], [0.0, 1.0], "g"),
            ap("b", [50.0, 0.0, 0.0], [0.0, 1.0], "g"),
        ];
        let mut scans = Vec::new();
        for k in 0..40 {
            let x = 1.0 + k as f64 * 1.3;
            let pos = [x, 2.0, 0.5];
            let ra = -38.0 - 23.0 * dist3(pos, aps[0].position).log10();
            let rb = -45.0 - 30.0 * dist3(pos, aps[1].position).max(1.0).log10();
            scans.push(Scan {
                time_s: k as f64,
                readings: vec![
                    RssiReading {
                        bssid: "a".into(),
                        rssi_dbm: ra,
                    },
                    RssiReading {
                        bssid: "b".into(),
                        rssi_dbm: rb,
                    },
                    RssiReading {
                        bssid: "zz".into(),
                        rssi_dbm: -80.0,
                    },
                ],
                gt: Some(pos),
            });
        }
        let fit = fit_path_loss(&aps, &scans).expect("fit");
        assert_eq!(fit.unknown_readings, 40);
        assert_eq!(fit.global.readings, 80);
        let a = &fit.per_ap[0];
        assert!(a.fitted && (a.eta - 2.3).abs() < 1e-9 && (a.rssi_d0_dbm + 38.0).abs() < 1e-9);
        assert!(a.sigma_db < 1e-6);
        let b = &fit.per_ap[1];
        assert!(b.fitted && (b.eta - 3.0).abs() < 1e-9 && (b.rssi_d0_dbm + 45.0).abs() < 1e-9);
        // The global fit mixes both: a real residual spread.
        assert!(fit.global.sigma_db > 0.5);
        let p = fit.to_params();
        assert_eq!(p.per_ap.len(), 2);
    }

    #[test]
    fn the_fit_needs_positioned_readings_at_several_distances() {
        let aps = vec![ap("a", [0.0; 3], [0.0, 1.0], "g")];
        let mut s = scan(&[("a", -50.0)]);
        assert_eq!(
            fit_path_loss(&aps, std::slice::from_ref(&s)),
            Err(WifiError::NoPositionedReadings)
        );
        s.gt = Some([3.0, 0.0, 0.0]);
        let same = vec![s.clone(), s.clone(), s];
        assert_eq!(fit_path_loss(&aps, &same), Err(WifiError::Degenerate(3)));
    }
}
