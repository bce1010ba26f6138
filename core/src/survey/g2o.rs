//! The g2o text format for pose graphs: `VERTEX_SE2`, `VERTEX_SE3:QUAT`, `EDGE_SE2` and
//! `EDGE_SE3:QUAT` lines. Other known g2o tags (`FIX`, landmarks, parameters) are
//! skipped and counted; a malformed line of a supported tag is an error naming the line.

use super::{Gallery, Node, PoseGraph};
use crate::error::{FormatError, Location, Result, Warning};
use crate::geometry::Pose2;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// A g2o vertex: planar or 3-D.
#[derive(Clone, Debug, PartialEq)]
pub struct G2oVertex {
    pub id: i64,
    /// Position (z = 0 for SE2 vertices).
    pub position: [f64; 3],
    /// Yaw (SE2 theta, or the heading of an SE3 orientation).
    pub yaw: f64,
    /// `[qx, qy, qz, qw]` for SE3 vertices.
    pub quaternion: Option<[f64; 4]>,
}

/// A g2o edge with its measurement and upper-triangular information entries.
#[derive(Clone, Debug, PartialEq)]
pub struct G2oEdge {
    pub from: i64,
    pub to: i64,
    /// SE2: `[dx, dy, dtheta]`; SE3: `[x, y, z, qx, qy, qz, qw]`.
    pub measurement: Vec<f64>,
    pub information: Vec<f64>,
}

/// A parsed g2o file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct G2oGraph {
    pub vertices: Vec<G2oVertex>,
    pub edges: Vec<G2oEdge>,
    pub warnings: Vec<Warning>,
}

fn numbers(
    path: &Path,
    line: u64,
    tag: &str,
    fields: &[&str],
    expected: usize,
) -> Result<Vec<f64>> {
    if fields.len() != expected {
        return Err(FormatError::invalid(
            Location::line(path, line),
            format!("{tag} expects {expected} values, found {}", fields.len()),
        ));
    }
    fields
        .iter()
        .map(|s| match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(FormatError::invalid(
                Location::line(path, line),
                format!("{tag}: `{s}` is not a finite number"),
            )),
        })
        .collect()
}

fn id(path: &Path, line: u64, s: &str) -> Result<i64> {
    s.parse::<i64>().map_err(|_| {
        FormatError::invalid(
            Location::line(path, line),
            format!("expected an integer vertex id, found `{s}`"),
        )
    })
}

fn yaw_of(q: [f64; 4]) -> f64 {
    let [x, y, z, w] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Parses g2o text; `path` is only used in messages.
pub fn parse_g2o(path: &Path, text: &str) -> Result<G2oGraph> {
    let mut graph = G2oGraph::default();
    let mut skipped: HashMap<String, (usize, u64)> = HashMap::new();
    let mut seen: HashMap<i64, u64> = HashMap::new();
    // The line of each edge, for errors found once every vertex is known.
    let mut edge_lines: Vec<u64> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i as u64 + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        let mut parts = content.split_whitespace();
        let Some(tag) = parts.next() else { continue };
        let rest: Vec<&str> = parts.collect();
        match tag {
            "VERTEX_SE2" | "VERTEX_SE3:QUAT" => {
                let Some((first, values)) = rest.split_first() else {
                    return Err(FormatError::invalid(
                        Location::line(path, line),
                        format!("{tag} needs a vertex id"),
                    ));
                };
                let vid = id(path, line, first)?;
                if let Some(prev) = seen.insert(vid, line) {
                    return Err(FormatError::invalid(
                        Location::line(path, line),
                        format!("vertex {vid} defined twice (first on line {prev})"),
                    ));
                }
                let vertex = if tag == "VERTEX_SE2" {
                    let v = numbers(path, line, tag, values, 3)?;
                    G2oVertex {
                        id: vid,
                        position: [v[0], v[1], 0.0],
                        yaw: v[2],
                        quaternion: None,
                    }
                } else {
                    let v = numbers(path, line, tag, values, 7)?;
                    let q = [v[3], v[4], v[5], v[6]];
                    G2oVertex {
                        id: vid,
                        position: [v[0], v[1], v[2]],
                        yaw: yaw_of(q),
                        quaternion: Some(q),
                    }
                };
                graph.vertices.push(vertex);
            }
            "EDGE_SE2" | "EDGE_SE3:QUAT" => {
                let (n_meas, n_info) = if tag == "EDGE_SE2" { (3, 6) } else { (7, 21) };
                if rest.len() < 2 {
                    return Err(FormatError::invalid(
                        Location::line(path, line),
                        format!("{tag} needs two vertex ids"),
                    ));
                }
                let (from, to) = (id(path, line, rest[0])?, id(path, line, rest[1])?);
                let v = numbers(path, line, tag, &rest[2..], n_meas + n_info)?;
                edge_lines.push(line);
                graph.edges.push(G2oEdge {
                    from,
                    to,
                    measurement: v[..n_meas].to_vec(),
                    information: v[n_meas..].to_vec(),
                });
            }
            _ => {
                let entry = skipped.entry(tag.to_string()).or_insert((0, line));
                entry.0 += 1;
            }
        }
    }
    for (edge, line) in graph.edges.iter().zip(&edge_lines) {
        for end in [edge.from, edge.to] {
            if !seen.contains_key(&end) {
                return Err(FormatError::invalid(
                    Location::line(path, *line),
                    format!("the edge names vertex {end}, which is not defined"),
                ));
            }
        }
    }
    let mut skipped: Vec<(String, (usize, u64))> = skipped.into_iter().collect();
    skipped.sort_by_key(|(_, (_, first))| *first);
    // Nothing a g2o reader knows: another format (a JSON or CSV file given by mistake),
    // not an empty graph.
    if graph.vertices.is_empty()
        && graph.edges.is_empty()
        && let Some((tag, (_, first))) = skipped.iter().find(|(tag, _)| tag != "FIX")
    {
        return Err(FormatError::invalid(
            Location::line(path, *first),
            format!(
                "not a g2o file: no VERTEX_SE2, VERTEX_SE3:QUAT, EDGE_SE2 or EDGE_SE3:QUAT line, and this one starts with `{}`",
                crate::error::shorten(tag, 40)
            ),
        ));
    }
    for (tag, (count, first)) in skipped {
        if tag != "FIX" {
            graph.warnings.push(Warning::new(
                &Location::line(path, first),
                format!("{count} `{tag}` line(s) not used (timtam reads VERTEX_SE2/SE3:QUAT and EDGE_SE2/SE3:QUAT)"),
            ));
        }
    }
    Ok(graph)
}

impl G2oGraph {
    /// The graph as timtam nodes and edges; each node takes the gallery whose vertical
    /// bounds hold it (the first such, in file order).
    pub fn to_pose_graph(&self, galleries: &[Gallery]) -> PoseGraph {
        let mut index = HashMap::new();
        let nodes = self
            .vertices
            .iter()
            .enumerate()
            .map(|(i, v)| {
                index.insert(v.id, i);
                let z = v.position[2];
                let gallery = galleries
                    .iter()
                    .find(|g| z >= g.z_min && z <= g.z_max)
                    .map(|g| g.gallery.clone());
                Node {
                    node_id: v.id.to_string(),
                    position: v.position,
                    gallery,
                }
            })
            .collect();
        let edges = self
            .edges
            .iter()
            .filter_map(|e| Some((*index.get(&e.from)?, *index.get(&e.to)?)))
            .collect();
        PoseGraph { nodes, edges }
    }
}

/// Writes planar poses and relative-pose edges as g2o text (`VERTEX_SE2`, `EDGE_SE2`
/// with the given upper-triangular information `[I11, I12, I13, I22, I23, I33]`).
pub fn write_g2o(poses: &[Pose2], edges: &[(usize, usize, [f64; 6])]) -> String {
    let mut out = String::new();
    for (i, p) in poses.iter().enumerate() {
        let _ = writeln!(out, "VERTEX_SE2 {i} {} {} {}", p.x, p.y, p.theta);
    }
    for &(a, b, info) in edges {
        let (Some(pa), Some(pb)) = (poses.get(a), poses.get(b)) else {
            continue;
        };
        let d = pa.between(pb);
        let _ = write!(out, "EDGE_SE2 {a} {b} {} {} {}", d.x, d.y, d.theta);
        for v in info {
            let _ = write!(out, " {v}");
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_both_kinds_and_skips_others() {
        let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1.5 0 0.1\nFIX 0\nEDGE_SE2 0 1 1.5 0 0.1 500 0 0 500 0 5000\n\
                    VERTEX_SE3:QUAT 7 1 2 3 0 0 0.7071067811865476 0.7071067811865476\nVERTEX_XY 9 1 1\n";
        let g = parse_g2o(Path::new("g.g2o"), text).unwrap();
        assert_eq!(g.vertices.len(), 3);
        assert_eq!(g.edges.len(), 1);
        assert!((g.vertices[2].yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert_eq!(g.warnings.len(), 1, "VERTEX_XY is reported, FIX is not");
    }

    #[test]
    fn malformed_line_is_named() {
        let e = parse_g2o(
            Path::new("g.g2o"),
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 zero 0\n",
        )
        .unwrap_err()
        .to_string();
        assert_eq!(e, "g.g2o:2: VERTEX_SE2: `zero` is not a finite number");
        let e = parse_g2o(Path::new("g.g2o"), "EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("g.g2o:1: EDGE_SE2 expects 9 values"), "{e}");
    }

    #[test]
    fn another_format_is_refused_not_read_as_an_empty_graph() {
        let e = parse_g2o(
            Path::new("map.json"),
            "{\n  \"format\": \"timtam-map/1\"\n}\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("map.json:1: not a g2o file"), "{e}");
        // An empty file, or one of comments, is an empty graph.
        let g = parse_g2o(Path::new("e.g2o"), "# nothing yet\n\n").unwrap();
        assert!(g.vertices.is_empty() && g.warnings.is_empty());
    }

    #[test]
    fn round_trip() {
        let poses = vec![
            Pose2::new(0.0, 0.0, 0.0),
            Pose2::new(1.0, 0.5, 0.3),
            Pose2::new(2.0, 1.5, -0.2),
        ];
        let info = [100.0, 0.0, 0.0, 100.0, 0.0, 1000.0];
        let text = write_g2o(&poses, &[(0, 1, info), (1, 2, info)]);
        let g = parse_g2o(Path::new("g"), &text).unwrap();
        for (v, p) in g.vertices.iter().zip(&poses) {
            assert_eq!(v.position, [p.x, p.y, 0.0]);
            assert_eq!(v.yaw, p.theta);
        }
        assert_eq!(g.edges[1].information, info.to_vec());
        assert_eq!(write_g2o(&poses, &[(0, 1, info), (1, 2, info)]), text);
    }
}
