//! Data out to the tools engineers already use: GeoJSON of anchors, nodes, access
//! points and results (local metric coordinates); g2o of the anchored reference
//! trajectory and of the pose graph; Rerun recordings ([`rerun`]). The mosaic layers go
//! to GIS with the world files `map::write_map` writes beside them, or as GeoTIFFs with
//! their CRS, nodata and mask ([`geotiff`]). The map for the mine's planning software as
//! DXF ([`dxf`]); GeoJSON and GeoTIFF also in the mine grid ([`layers_in_grid`]).

pub mod dxf;
pub mod geotiff;
#[cfg(feature = "rerun")]
pub mod rerun;

use crate::anchors::{AdjustmentNoise, ReferencePoses};
use crate::geometry::Pose2;
use crate::pipeline::QueryResult;
use crate::survey::{Role, SurveyData};
use serde_json::{Value, json};
use std::fmt::Write as _;

/// The `crs` member every timtam GeoJSON carries: coordinates are the survey's local
/// metric world frame (x east-ish, y north-ish, metres), not WGS 84.
pub fn local_crs() -> Value {
    json!({
        "type": "name",
        "properties": {
            "name": "LOCAL_CS[\"timtam survey world frame\",LOCAL_DATUM[\"survey\",0],UNIT[\"metre\",1],AXIS[\"x\",EAST],AXIS[\"y\",NORTH]]"
        }
    })
}

fn point(x: f64, y: f64, z: Option<f64>, properties: Value) -> Value {
    let coordinates = match z {
        Some(z) => json!([x, y, z]),
        None => json!([x, y]),
    };
    json!({
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": coordinates},
        "properties": properties,
    })
}

/// One GeoJSON file's worth: a FeatureCollection whose features share one geometry
/// type, so GIS tools read it as one layer.
#[derive(Clone, Debug, PartialEq)]
pub struct GeoJsonLayer {
    /// The file stem: `anchors`, `nodes`, `edges`, `access_points` or `results`.
    pub name: &'static str,
    pub geometry: &'static str,
    pub document: Value,
}

/// Anchors, pose-graph nodes, edges, access points and (optionally) refinement
/// results as GeoJSON layers, one per kind (each of one geometry type; empty kinds
/// left out). Every feature has an `id`, a `kind` and a `level` (the frames' own level
/// for anchors and results; for nodes, edges and access points their gallery's level
/// as `gallery_levels` gives it ([`crate::survey::gallery_levels`]), null where no frame
/// was near or an edge joins two levels).
pub fn geojson_layers(
    survey: &SurveyData,
    anchors: &[crate::survey::Anchor],
    results: &[QueryResult],
    gallery_levels: &std::collections::BTreeMap<String, Option<String>>,
) -> Vec<GeoJsonLayer> {
    let level_of_gallery = |g: Option<&str>| -> Option<String> {
        g.and_then(|g| gallery_levels.get(g).cloned().flatten())
    };
    let frame_level: std::collections::HashMap<&str, &Option<String>> = survey
        .frames
        .iter()
        .map(|f| (f.frame_id.as_str(), &f.level))
        .collect();
    let mut layers: Vec<(&'static str, &'static str, Vec<Value>)> = Vec::new();
    let anchors = anchors
        .iter()
        .map(|a| {
            point(
                a.pose.x,
                a.pose.y,
                None,
                json!({
                    "id": a.frame_id,
                    "kind": "anchor",
                    "level": frame_level.get(a.frame_id.as_str()).copied().cloned().flatten(),
                    "frame_id": a.frame_id,
                    "theta": a.pose.theta,
                }),
            )
        })
        .collect();
    layers.push(("anchors", "Point", anchors));
    if let Some(graph) = &survey.graph {
        let nodes = graph
            .nodes
            .iter()
            .map(|n| {
                point(
                    n.position[0],
                    n.position[1],
                    Some(n.position[2]),
                    json!({
                        "id": n.node_id,
                        "kind": "node",
                        "level": level_of_gallery(n.gallery.as_deref()),
                        "node_id": n.node_id,
                        "gallery": n.gallery,
                    }),
                )
            })
            .collect();
        layers.push(("nodes", "Point", nodes));
        let edges = graph
            .edges
            .iter()
            .filter_map(|&(a, b)| {
                let (na, nb) = (graph.nodes.get(a)?, graph.nodes.get(b)?);
                let (la, lb) = (
                    level_of_gallery(na.gallery.as_deref()),
                    level_of_gallery(nb.gallery.as_deref()),
                );
                Some(json!({
                    "type": "Feature",
                    "geometry": {"type": "LineString", "coordinates": [na.position, nb.position]},
                    "properties": {
                        "id": format!("{}-{}", na.node_id, nb.node_id),
                        "kind": "edge",
                        "level": if la == lb { la } else { None },
                        "from": na.node_id,
                        "to": nb.node_id,
                    },
                }))
            })
            .collect();
        layers.push(("edges", "LineString", edges));
    }
    let access_points = survey
        .access_points
        .iter()
        .map(|ap| {
            point(
                ap.position[0],
                ap.position[1],
                Some(ap.position[2]),
                json!({
                    "id": ap.bssid,
                    "kind": "access_point",
                    "level": level_of_gallery(Some(&ap.gallery)),
                    "bssid": ap.bssid,
                    "gallery": ap.gallery,
                    "normal_x": ap.normal[0],
                    "normal_y": ap.normal[1],
                }),
            )
        })
        .collect();
    layers.push(("access_points", "Point", access_points));
    let mut result_points = Vec::new();
    for r in results {
        for (which, p) in [
            ("coarse", Some(r.coarse)),
            ("refined", Some(r.refined)),
            ("gt", r.gt),
        ] {
            let Some(p) = p else { continue };
            result_points.push(point(
                p.x,
                p.y,
                None,
                json!({
                    "id": format!("{}/{which}", r.frame_id),
                    "kind": format!("result_{which}"),
                    "level": r.level,
                    "frame_id": r.frame_id,
                    "theta": p.theta,
                    "applied": r.applied,
                    "confidence": r.confidence,
                }),
            ));
        }
    }
    layers.push(("results", "Point", result_points));
    layers
        .into_iter()
        .filter(|(_, _, features)| !features.is_empty())
        .map(|(name, geometry, features)| GeoJsonLayer {
            name,
            geometry,
            document: json!({
                "type": "FeatureCollection",
                "name": format!("{} {name}", survey.manifest.name),
                "crs": local_crs(),
                "features": features,
            }),
        })
        .collect()
}

/// The `crs` member of a GeoJSON in the mine grid (`--grid`).
pub fn grid_crs() -> Value {
    json!({
        "type": "name",
        "properties": {
            "name": "LOCAL_CS[\"mine grid through control.csv\",LOCAL_DATUM[\"mine grid\",0],UNIT[\"metre\",1],AXIS[\"easting\",EAST],AXIS[\"northing\",NORTH]]"
        }
    })
}

/// The layers moved into the mine grid: every coordinate through `grid_from_survey`
/// (heights kept), every `theta` turned by the grid's rotation, and the grid's CRS.
pub fn layers_in_grid(layers: &mut [GeoJsonLayer], grid: &crate::plan::GridTransform) {
    fn coordinates(v: &mut Value, grid: &crate::plan::GridTransform) {
        let Value::Array(items) = v else { return };
        if items.first().is_some_and(Value::is_number) {
            if let (Some(x), Some(y)) = (items[0].as_f64(), items.get(1).and_then(Value::as_f64)) {
                let [e, n] = grid.grid_from_survey([x, y]);
                items[0] = json!(e);
                items[1] = json!(n);
            }
        } else {
            for item in items {
                coordinates(item, grid);
            }
        }
    }
    for layer in layers {
        let doc = &mut layer.document;
        doc["crs"] = grid_crs();
        let Some(features) = doc["features"].as_array_mut() else {
            continue;
        };
        for f in features {
            coordinates(&mut f["geometry"]["coordinates"], grid);
            if let Some(theta) = f["properties"]["theta"].as_f64() {
                f["properties"]["theta"] = json!(grid.heading_in_grid(theta));
            }
        }
    }
}

/// Writes each layer as `dir/<name>.geojson`, each file atomically; returns the paths.
pub fn write_geojson(
    dir: &std::path::Path,
    layers: &[GeoJsonLayer],
) -> Result<Vec<std::path::PathBuf>, crate::error::FormatError> {
    crate::io::create_dir_all(dir)?;
    let mut written = Vec::new();
    for layer in layers {
        let path = dir.join(format!("{}.geojson", layer.name));
        let text = format!("{:#}\n", layer.document);
        crate::io::write_atomic(&path, text.as_bytes())?;
        written.push(path);
    }
    Ok(written)
}

/// Upper-triangular information `[I11, I12, I13, I22, I23, I33]` of an odometry step
/// of `distance` metres under `noise`.
fn odometry_information(noise: &AdjustmentNoise, distance: f64) -> [f64; 6] {
    let st = noise.odom_translation.0 + noise.odom_translation.1 * distance;
    let sr = noise.odom_rotation.0 + noise.odom_rotation.1 * distance;
    let (it, ir) = (1.0 / (st * st), 1.0 / (sr * sr));
    [it, 0.0, 0.0, it, 0.0, ir]
}

/// The anchored reference trajectory as g2o: a `VERTEX_SE2` per placed reference frame
/// (in time order, ids 0..), an `EDGE_SE2` between consecutive frames of one level with
/// the odometry's relative pose and its information. Returns the text and the frame id
/// of each vertex.
pub fn trajectory_g2o(
    survey: &SurveyData,
    poses: &ReferencePoses,
    noise: &AdjustmentNoise,
) -> (String, Vec<String>) {
    let mut order: Vec<usize> = (0..survey.frames.len())
        .filter(|&i| {
            survey.frames[i].role == Role::Reference
                && poses.world_from_vehicle.get(i).copied().flatten().is_some()
        })
        .collect();
    order.sort_by(|&a, &b| survey.frames[a].time_s.total_cmp(&survey.frames[b].time_s));
    let vertices: Vec<Pose2> = order
        .iter()
        .filter_map(|&i| poses.world_from_vehicle.get(i).copied().flatten())
        .collect();
    // Vertices at the anchored poses; each edge is the odometry's step where both frames
    // have odometry (the adjustment's input constraint), else the anchored step.
    let mut text = crate::survey::write_g2o(&vertices, &[]);
    for k in 1..order.len() {
        let (fa, fb) = (&survey.frames[order[k - 1]], &survey.frames[order[k]]);
        if fa.level != fb.level {
            continue;
        }
        let step = match (fa.odom, fb.odom) {
            (Some(a), Some(b)) => a.between(&b),
            _ => vertices[k - 1].between(&vertices[k]),
        };
        let info: Vec<String> = odometry_information(noise, step.x.hypot(step.y))
            .iter()
            .map(|v| v.to_string())
            .collect();
        let _ = writeln!(
            text,
            "EDGE_SE2 {} {k} {} {} {} {}",
            k - 1,
            step.x,
            step.y,
            step.theta,
            info.join(" ")
        );
    }
    let ids = order
        .iter()
        .map(|&i| survey.frames[i].frame_id.clone())
        .collect();
    (text, ids)
}

/// What [`write_g2o`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct G2oFiles {
    /// `trajectory.g2o`'s vertex count (one per placed reference frame).
    pub trajectory_vertices: usize,
    /// Whether `pose_graph.g2o` was written (the survey has a pose graph).
    pub pose_graph: bool,
}

/// Writes the anchored trajectory (`trajectory.g2o` with `trajectory_vertices.csv`,
/// vertex id → frame id) and the mine's pose graph (`pose_graph.g2o` with
/// `pose_graph_vertices.csv`, vertex id → node id, height and gallery, where the survey
/// has one) into `dir`, each file atomically.
pub fn write_g2o(
    dir: &std::path::Path,
    survey: &SurveyData,
    poses: &ReferencePoses,
    noise: &AdjustmentNoise,
) -> Result<G2oFiles, crate::error::FormatError> {
    crate::io::create_dir_all(dir)?;
    let (text, ids) = trajectory_g2o(survey, poses, noise);
    crate::io::write_atomic(&dir.join("trajectory.g2o"), text.as_bytes())?;
    let mut map = String::from("vertex,frame_id\n");
    for (i, id) in ids.iter().enumerate() {
        let _ = writeln!(map, "{i},{id}");
    }
    crate::io::write_atomic(&dir.join("trajectory_vertices.csv"), map.as_bytes())?;
    let graph = pose_graph_g2o(survey, 0.5);
    if let (Some(text), Some(nodes)) = (&graph, survey.graph.as_ref()) {
        crate::io::write_atomic(&dir.join("pose_graph.g2o"), text.as_bytes())?;
        // What planar g2o cannot hold: each vertex's node id, height and gallery.
        crate::survey::table::write_csv(
            &dir.join("pose_graph_vertices.csv"),
            &["vertex", "node_id", "z", "gallery"],
            nodes.nodes.iter().enumerate().map(|(i, node)| {
                vec![
                    i.to_string(),
                    node.node_id.clone(),
                    node.position[2].to_string(),
                    node.gallery.clone().unwrap_or_default(),
                ]
            }),
        )?;
    }
    Ok(G2oFiles {
        trajectory_vertices: ids.len(),
        pose_graph: graph.is_some(),
    })
}

/// The mine's pose graph as planar g2o: `VERTEX_SE2` per node (heading 0; the node's
/// height is not part of SE2), `EDGE_SE2` per edge with the nodes' relative offset and
/// an isotropic information of `1 / sigma_m²` (heading weakly, `1 / 1 rad²`).
pub fn pose_graph_g2o(survey: &SurveyData, sigma_m: f64) -> Option<String> {
    let graph = survey.graph.as_ref()?;
    let poses: Vec<Pose2> = graph
        .nodes
        .iter()
        .map(|n| Pose2::new(n.position[0], n.position[1], 0.0))
        .collect();
    let i = 1.0 / (sigma_m * sigma_m);
    let edges: Vec<(usize, usize, [f64; 6])> = graph
        .edges
        .iter()
        .map(|&(a, b)| (a, b, [i, 0.0, 0.0, i, 0.0, 1.0]))
        .collect();
    Some(crate::survey::write_g2o(&poses, &edges))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::survey::{Node, PoseGraph};

    #[test]
    fn pose_graph_round_trips_through_g2o() {
        let survey = SurveyData {
            graph: Some(PoseGraph {
                nodes: vec![
                    Node {
                        node_id: "a".into(),
                        position: [0.0, 0.0, 1.5],
                        gallery: None,
                    },
                    Node {
                        node_id: "b".into(),
                        position: [2.0, 0.5, 1.5],
                        gallery: None,
                    },
                    Node {
                        node_id: "c".into(),
                        position: [4.0, 1.0, 1.5],
                        gallery: None,
                    },
                ],
                edges: vec![(0, 1), (1, 2), (0, 2)],
            }),
            ..Default::default()
        };
        let text = pose_graph_g2o(&survey, 0.5).expect("a graph");
        let g = crate::survey::parse_g2o(std::path::Path::new("g"), &text).unwrap();
        assert_eq!(g.vertices.len(), 3);
        assert_eq!(g.edges.len(), 3);
        let back = g.to_pose_graph(&[]);
        assert_eq!(back.edges, vec![(0, 1), (1, 2), (0, 2)]);
        for (n, m) in back.nodes.iter().zip(&survey.graph.as_ref().unwrap().nodes) {
            assert_eq!(
                [n.position[0], n.position[1]],
                [m.position[0], m.position[1]]
            );
        }
        assert_eq!(g.edges[0].information, vec![4.0, 0.0, 0.0, 4.0, 0.0, 1.0]);
        assert_eq!(g.edges[0].measurement, vec![2.0, 0.5, 0.0]);
    }

    #[test]
    fn geojson_layers_name_their_local_crs_and_leave_empty_kinds_out() {
        let anchor = crate::survey::Anchor {
            frame_id: "r1".into(),
            pose: crate::survey::AnchorPose {
                x: 1.0,
                y: 2.0,
                theta: Some(0.5),
            },
            sigma: None,
        };
        let layers = geojson_layers(&SurveyData::default(), &[anchor], &[], &Default::default());
        assert_eq!(layers.len(), 1);
        let doc = &layers[0].document;
        assert_eq!(
            (layers[0].name, doc["type"].as_str()),
            ("anchors", Some("FeatureCollection"))
        );
        assert!(
            doc["crs"]["properties"]["name"]
                .as_str()
                .unwrap()
                .starts_with("LOCAL_CS")
        );
        assert_eq!(doc["features"][0]["properties"]["id"], "r1");
    }
}
