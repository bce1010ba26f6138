//! Simulated Wi-Fi: access points on the gallery walls, RSSI scans along both runs from
//! the log-distance model with shadowing and dropouts, a few unknown BSSIDs, stretches
//! with no known AP, and pose-graph nodes along the gallery centrelines.

use super::mine::{self, Leg, Mine};
use super::{Run, SimTruth};
use crate::rng::Rng;
use crate::survey::{AccessPoint, Gallery, Node, PoseGraph, RssiReading, Scan};
use crate::wifi::dist3;

pub(super) struct WifiSim {
    pub access_points: Vec<AccessPoint>,
    pub galleries: Vec<Gallery>,
    pub scans: Vec<Scan>,
    pub graph: PoseGraph,
}

const SENSITIVITY_DBM: f64 = -92.0;
const SCAN_PERIOD_S: f64 = 0.5;
const AP_HEIGHT_ABOVE_FLOOR: f64 = 3.6;

struct Emitter {
    bssid: String,
    position: [f64; 3],
    gallery: &'static str,
}

pub(super) fn simulate(
    mine: &Mine,
    runs: &[(&Run, &Vec<Leg>)],
    truth: &SimTruth,
    rng: &mut Rng,
) -> WifiSim {
    let mut galleries: Vec<Gallery> = mine
        .galleries
        .iter()
        .map(|g| Gallery {
            gallery: g.name.to_string(),
            z_min: g.floor_z,
            z_max: g.floor_z + mine::CEILING_ABOVE_FLOOR + 0.2,
            width_m: g.width_m,
        })
        .collect();
    galleries.push(Gallery {
        gallery: "ramp_1".into(),
        z_min: mine::LOWER_FLOOR_Z,
        z_max: mine::CEILING_ABOVE_FLOOR + 0.2,
        width_m: 5.0,
    });

    // Known APs every 8–20 m (a fifth of the main drift) on alternating walls of the
    // drifts; none in the crosscut, whose far end therefore hears no known AP.
    let mut emitters = Vec::new();
    let mut access_points = Vec::new();
    let spacing = (mine.length_m / 5.0).clamp(8.0, 20.0);
    for g in mine.galleries.iter().filter(|g| g.name != "crosscut_1") {
        let d = g.direction();
        let left = [-d[1], d[0]];
        let mut along = 6.0;
        let mut side = 1.0;
        while along < g.length() - 2.0 {
            let half = g.width_m / 2.0;
            let p = [
                g.a[0] + d[0] * along + side * half * left[0],
                g.a[1] + d[1] * along + side * half * left[1],
            ];
            let bssid = format!(
                "00:1a:2b:{:02x}:{:02x}:{:02x}",
                access_points.len() / 65536 % 256,
                access_points.len() / 256 % 256,
                access_points.len() % 256
            );
            let position = [
                round3(p[0]),
                round3(p[1]),
                round3(g.floor_z + AP_HEIGHT_ABOVE_FLOOR),
            ];
            access_points.push(AccessPoint {
                bssid: bssid.clone(),
                position,
                normal: [-side * left[0], -side * left[1]]
                    .map(|v: f64| if v.abs() < 1e-12 { 0.0 } else { v }),
                gallery: g.name.to_string(),
                rssi_d0_dbm: None,
                eta: None,
            });
            emitters.push(Emitter {
                bssid,
                position,
                gallery: g.name,
            });
            along += spacing;
            side = -side;
        }
    }
    // Unknown BSSIDs: a contractor's hotspot at the crosscut's far end and a
    // vehicle hotspot parked in the lower drift.
    if let Some(c) = mine.gallery("crosscut_1") {
        let p = [c.b[0] + 2.0, c.b[1] - 3.0, c.floor_z + 2.0];
        emitters.push(Emitter {
            bssid: "de:ad:be:ef:00:01".into(),
            position: p,
            gallery: c.name,
        });
    }
    if let Some(g) = mine.gallery("drift_2") {
        let p = [g.a[0] + g.length() * 0.5, g.a[1] - 2.5, g.floor_z + 1.8];
        emitters.push(Emitter {
            bssid: "02:00:5e:10:00:07".into(),
            position: p,
            gallery: g.name,
        });
    }

    // Scans twice a second along both runs.
    let mut scans = Vec::new();
    for (run, legs) in runs {
        let mut next_t = run.times.first().copied().unwrap_or(0.0);
        for (i, sample) in run.samples.iter().enumerate() {
            if run.times[i] < next_t {
                continue;
            }
            next_t = run.times[i] + SCAN_PERIOD_S;
            let pose = run.poses[i];
            let z = sample.floor_z + mine::RECEIVER_ABOVE_FLOOR;
            let receiver = [pose.x, pose.y, z];
            let gallery = legs[sample.leg].gallery;
            let mut readings = Vec::new();
            for e in &emitters {
                let d = dist3(receiver, e.position).max(1.0);
                let line_of_sight =
                    e.gallery == gallery || (d < 15.0 && (e.position[2] - z).abs() < 6.0);
                if !line_of_sight {
                    continue;
                }
                let rssi =
                    truth.rssi_d0_dbm - 10.0 * truth.eta * d.log10() + rng.gauss(truth.sigma_db);
                let dropped = rng.uniform() < 0.1;
                if rssi < SENSITIVITY_DBM || dropped {
                    continue;
                }
                readings.push(RssiReading {
                    bssid: e.bssid.clone(),
                    rssi_dbm: (rssi * 10.0).round() / 10.0,
                });
            }
            if readings.is_empty() {
                continue;
            }
            scans.push(Scan {
                time_s: (run.times[i] * 1000.0).round() / 1000.0,
                readings,
                gt: Some([
                    round3(receiver[0]),
                    round3(receiver[1]),
                    round3(receiver[2]),
                ]),
            });
        }
    }

    WifiSim {
        access_points,
        galleries,
        scans,
        graph: pose_graph(mine),
    }
}

fn round3(v: f64) -> f64 {
    format!("{v:.3}").parse().unwrap_or(v)
}

/// Nodes every 2 m along each gallery centreline (4 m along the ramp), joined in order,
/// with the junction and the ramp's ends connected.
fn pose_graph(mine: &Mine) -> PoseGraph {
    let mut graph = PoseGraph::default();
    let mut ranges: Vec<(&str, usize, usize)> = Vec::new();
    let z_of = |floor: f64| floor + mine::RECEIVER_ABOVE_FLOOR;
    for g in &mine.galleries {
        let first = graph.nodes.len();
        let n = (g.length() / 2.0).floor() as usize;
        let d = g.direction();
        for k in 0..=n {
            let s = k as f64 * 2.0;
            graph.nodes.push(Node {
                node_id: format!("{}_{k:03}", g.name),
                position: [
                    round3(g.a[0] + d[0] * s),
                    round3(g.a[1] + d[1] * s),
                    round3(z_of(g.floor_z)),
                ],
                gallery: Some(g.name.to_string()),
            });
            if k > 0 {
                graph
                    .edges
                    .push((graph.nodes.len() - 2, graph.nodes.len() - 1));
            }
        }
        ranges.push((g.name, first, graph.nodes.len() - 1));
    }
    // The ramp, resampled every 4 m, its height falling from the upper to the lower level.
    let ramp_len: f64 = mine
        .ramp
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum();
    let (mut acc, mut next) = (0.0, 0.0);
    let ramp_first = graph.nodes.len();
    for w in mine.ramp.windows(2) {
        let seg = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        while next <= acc + seg && seg > 0.0 {
            let t = (next - acc) / seg;
            let frac = next / ramp_len;
            let k = graph.nodes.len() - ramp_first;
            graph.nodes.push(Node {
                node_id: format!("ramp_1_{k:03}"),
                position: [
                    round3(w[0][0] + (w[1][0] - w[0][0]) * t),
                    round3(w[0][1] + (w[1][1] - w[0][1]) * t),
                    round3(z_of(mine::LOWER_FLOOR_Z * frac)),
                ],
                gallery: Some("ramp_1".into()),
            });
            if k > 0 {
                graph
                    .edges
                    .push((graph.nodes.len() - 2, graph.nodes.len() - 1));
            }
            next += 4.0;
        }
        acc += seg;
    }
    let ramp_last = graph.nodes.len() - 1;
    let nearest = |graph: &PoseGraph, range: (usize, usize), p: [f64; 3]| -> usize {
        (range.0..=range.1)
            .min_by(|&a, &b| {
                dist3(graph.nodes[a].position, p).total_cmp(&dist3(graph.nodes[b].position, p))
            })
            .unwrap_or(range.0)
    };
    let find = |name: &str| ranges.iter().find(|r| r.0 == name).map(|r| (r.1, r.2));
    if let (Some(drift), Some(cross)) = (find("drift_1"), find("crosscut_1")) {
        let j = nearest(&graph, drift, graph.nodes[cross.0].position);
        graph.edges.push((j, cross.0));
        graph.edges.push((cross.1, ramp_first));
    }
    if let Some(lower) = find("drift_2") {
        graph.edges.push((ramp_last, lower.0));
    }
    graph
}
