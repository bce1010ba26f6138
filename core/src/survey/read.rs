//! The survey's tables read and checked row by row (`frames.csv`, `anchors.csv`,
//! `galleries.csv`, `access_points.csv`, `rssi.csv`, the pose graph): every error names
//! the file, line and column, and rows that can be read past are warnings.

use super::table::{self, Table};
use super::{
    AccessPoint, Anchor, AnchorPose, CoarseSigma, Frame, Gallery, Manifest, Node, PoseGraph, Role,
    RssiReading, Scan, parse_g2o,
};
use crate::error::{FormatError, Location, Result, Warning};
use crate::geometry::Pose2;
use std::collections::HashMap;
use std::path::Path;

fn pose_group(t: &Table, row: &table::Row, names: [&'static str; 3]) -> Result<Option<Pose2>> {
    let cols = names.map(|n| t.col(n));
    Ok(t.group(row, cols, &[])?
        .map(|[x, y, th]| Pose2::new(x.unwrap_or(0.0), y.unwrap_or(0.0), th.unwrap_or(0.0))))
}

pub(super) fn read_frames(path: &Path, manifest: &Manifest) -> Result<Vec<Frame>> {
    let t = Table::read(path)?;
    let c_id = t.required("frame_id")?;
    let c_cam = t.required("camera")?;
    let c_img = t.required("image")?;
    let c_role = t.required("role")?;
    let c_time = t.col("time_s");
    let c_level = t.col("level");
    let mut frames: Vec<Frame> = Vec::with_capacity(t.rows.len());
    let mut seen: HashMap<String, u64> = HashMap::new();
    for row in &t.rows {
        let frame_id = t.req_str(row, c_id)?.to_string();
        if let Some(first) = seen.insert(frame_id.clone(), row.line) {
            return Err(t.err(
                row,
                "frame_id",
                format!("duplicate frame_id `{frame_id}` (first on line {first})"),
            ));
        }
        let cam_id = t.req_str(row, c_cam)?;
        let camera = manifest
            .cameras
            .iter()
            .position(|c| c.id == cam_id)
            .ok_or_else(|| {
                let known: Vec<&str> = manifest.cameras.iter().map(|c| c.id.as_str()).collect();
                t.err(
                    row,
                    "camera",
                    format!(
                        "unknown camera `{cam_id}` (survey.json has: {})",
                        known.join(", ")
                    ),
                )
            })?;
        let role = match t.req_str(row, c_role)? {
            "reference" => Role::Reference,
            "query" => Role::Query,
            other => {
                return Err(t.err(
                    row,
                    "role",
                    format!("expected `reference` or `query`, found `{other}`"),
                ));
            }
        };
        let time_s = t.f64(row, c_time)?.unwrap_or(frames.len() as f64);
        let surveyed = t
            .group(row, [t.col("x"), t.col("y"), t.col("theta")], &["theta"])?
            .map(|[x, y, theta]| AnchorPose {
                x: x.unwrap_or(0.0),
                y: y.unwrap_or(0.0),
                theta,
            });
        let coarse = pose_group(&t, row, ["coarse_x", "coarse_y", "coarse_theta"])?;
        let sigma_names = [
            "coarse_sigma_axial_m",
            "coarse_sigma_traverse_m",
            "coarse_sigma_theta_rad",
        ];
        let coarse_sigma = t
            .group(row, sigma_names.map(|n| t.col(n)), &[])?
            .map(|[a, tr, th]| CoarseSigma {
                axial_m: a.unwrap_or(0.0),
                traverse_m: tr.unwrap_or(0.0),
                theta_rad: th.unwrap_or(0.0),
            });
        if coarse_sigma.is_some() && coarse.is_none() {
            return Err(t.err(
                row,
                sigma_names[0],
                "a coarse sigma is given without coarse_x, coarse_y, coarse_theta",
            ));
        }
        frames.push(Frame {
            frame_id,
            time_s,
            camera,
            image: t.req_str(row, c_img)?.to_string(),
            role,
            level: t.str(row, c_level).map(str::to_string),
            odom: pose_group(&t, row, ["odom_x", "odom_y", "odom_theta"])?,
            surveyed,
            coarse,
            coarse_sigma,
            gt: pose_group(&t, row, ["gt_x", "gt_y", "gt_theta"])?,
        });
    }
    Ok(frames)
}

pub(super) fn read_anchors(
    path: &Path,
    frames: &[Frame],
    warnings: &mut Vec<Warning>,
) -> Result<Vec<Anchor>> {
    let t = Table::read(path)?;
    let c_id = t.required("frame_id")?;
    let cx = t.required("x")?;
    let cy = t.required("y")?;
    let ct = t.col("theta");
    let mut anchors: Vec<Anchor> = Vec::new();
    for row in &t.rows {
        let frame_id = t.req_str(row, c_id)?.to_string();
        let Some(frame) = frames.iter().find(|f| f.frame_id == frame_id) else {
            let why = if frames.is_empty() {
                format!("no frame `{frame_id}`: frames.csv has no frames (only its header)")
            } else {
                format!("no frame `{frame_id}` in frames.csv")
            };
            return Err(t.err(row, "frame_id", why));
        };
        if frame.role != Role::Reference {
            warnings.push(Warning::new(
                &t.loc(row, "frame_id"),
                format!("`{frame_id}` is a query frame: anchor ignored"),
            ));
            continue;
        }
        if anchors.iter().any(|a| a.frame_id == frame_id) {
            return Err(t.err(
                row,
                "frame_id",
                format!("frame `{frame_id}` is anchored twice"),
            ));
        }
        let pose = AnchorPose {
            x: t.req_f64(row, cx)?,
            y: t.req_f64(row, cy)?,
            theta: t.f64(row, ct)?,
        };
        anchors.push(Anchor {
            frame_id,
            pose,
            sigma: None,
        });
    }
    Ok(anchors)
}

pub(super) fn read_galleries(path: &Path) -> Result<Vec<Gallery>> {
    let t = Table::read(path)?;
    let (cg, c0, c1, cw) = (
        t.required("gallery")?,
        t.required("z_min")?,
        t.required("z_max")?,
        t.required("width_m")?,
    );
    let mut out: Vec<Gallery> = Vec::new();
    for row in &t.rows {
        let gallery = t.req_str(row, cg)?.to_string();
        if out.iter().any(|g| g.gallery == gallery) {
            return Err(t.err(row, "gallery", format!("gallery `{gallery}` appears twice")));
        }
        let (z_min, z_max, width_m) = (
            t.req_f64(row, c0)?,
            t.req_f64(row, c1)?,
            t.req_f64(row, cw)?,
        );
        if z_max < z_min {
            return Err(t.err(
                row,
                "z_max",
                format!("z_max {z_max} is below z_min {z_min}"),
            ));
        }
        if width_m <= 0.0 {
            return Err(t.err(
                row,
                "width_m",
                format!("width must be positive, found {width_m}"),
            ));
        }
        out.push(Gallery {
            gallery,
            z_min,
            z_max,
            width_m,
        });
    }
    Ok(out)
}

pub(super) fn read_access_points(
    path: &Path,
    galleries: &[Gallery],
    warnings: &mut Vec<Warning>,
) -> Result<Vec<AccessPoint>> {
    let t = Table::read(path)?;
    let cb = t.required("bssid")?;
    let [cx, cy, cz, cnx, cny, cg] =
        ["x", "y", "z", "normal_x", "normal_y", "gallery"].map(|n| t.col(n));
    for c in [cx, cy, cz, cnx, cny, cg] {
        t.required(c.name)?;
    }
    let (cd0, ceta) = (t.col("rssi_d0_dbm"), t.col("eta"));
    let mut out: Vec<AccessPoint> = Vec::new();
    for row in &t.rows {
        let bssid = t.req_str(row, cb)?.to_ascii_lowercase();
        if out.iter().any(|a| a.bssid == bssid) {
            return Err(t.err(
                row,
                "bssid",
                format!("access point `{bssid}` appears twice"),
            ));
        }
        let gallery = t.req_str(row, cg)?.to_string();
        if !galleries.is_empty() && !galleries.iter().any(|g| g.gallery == gallery) {
            return Err(t.err(
                row,
                "gallery",
                format!("gallery `{gallery}` is not in galleries.csv"),
            ));
        }
        let normal = [t.req_f64(row, cnx)?, t.req_f64(row, cny)?];
        if normal[0].hypot(normal[1]) < 1e-9 {
            warnings.push(Warning::new(
                &t.loc(row, "normal_x"),
                format!("access point `{bssid}` has a zero-length wall normal: only its gallery's vertical bounds constrain nodes"),
            ));
        }
        let eta = t.f64(row, ceta)?;
        if let Some(e) = eta
            && e <= 0.0
        {
            return Err(t.err(
                row,
                "eta",
                format!("path-loss exponent must be positive, found {e}"),
            ));
        }
        out.push(AccessPoint {
            bssid,
            position: [
                t.req_f64(row, cx)?,
                t.req_f64(row, cy)?,
                t.req_f64(row, cz)?,
            ],
            normal,
            gallery,
            rssi_d0_dbm: t.f64(row, cd0)?,
            eta,
        });
    }
    Ok(out)
}

pub(super) fn read_rssi(path: &Path, warnings: &mut Vec<Warning>) -> Result<Vec<Scan>> {
    let t = Table::read(path)?;
    let (ct, cb, cr) = (
        t.required("time_s")?,
        t.required("bssid")?,
        t.required("rssi_dbm")?,
    );
    let gt_cols = [t.col("gt_x"), t.col("gt_y"), t.col("gt_z")];
    let mut scans: Vec<Scan> = Vec::new();
    let mut index_of: HashMap<u64, usize> = HashMap::new();
    for row in &t.rows {
        let time_s = t.req_f64(row, ct)?;
        let bssid = t.req_str(row, cb)?.to_ascii_lowercase();
        let rssi_dbm = t.req_f64(row, cr)?;
        let gt = t
            .group(row, gt_cols, &[])?
            .map(|[x, y, z]| [x.unwrap_or(0.0), y.unwrap_or(0.0), z.unwrap_or(0.0)]);
        let i = *index_of.entry(time_s.to_bits()).or_insert_with(|| {
            scans.push(Scan {
                time_s,
                readings: Vec::new(),
                gt,
            });
            scans.len() - 1
        });
        let scan = &mut scans[i];
        if gt.is_some() && scan.gt.is_some() && gt != scan.gt {
            warnings.push(Warning::new(
                &t.loc(row, "gt_x"),
                "ground truth differs from the scan's first row: first row kept",
            ));
        }
        if scan.readings.iter().any(|r| r.bssid == bssid) {
            warnings.push(Warning::new(
                &t.loc(row, "bssid"),
                format!("`{bssid}` heard twice in one scan: first reading kept"),
            ));
            continue;
        }
        scan.readings.push(RssiReading { bssid, rssi_dbm });
    }
    scans.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    Ok(scans)
}

pub(super) fn read_graph(
    root: &Path,
    galleries: &[Gallery],
    warnings: &mut Vec<Warning>,
) -> Result<Option<PoseGraph>> {
    let nodes_path = root.join("nodes.csv");
    let edges_path = root.join("edges.csv");
    let g2o_path = root.join("graph.g2o");
    if nodes_path.exists() {
        if g2o_path.exists() {
            warnings.push(Warning::new(
                &Location::file(&g2o_path),
                "nodes.csv is present: graph.g2o ignored",
            ));
        }
        let t = Table::read(&nodes_path)?;
        let c_id = t.required("node_id")?;
        let (cx, cy, cz) = (t.required("x")?, t.required("y")?, t.col("z"));
        let cg = t.col("gallery");
        let mut graph = PoseGraph::default();
        let mut index: HashMap<String, usize> = HashMap::new();
        for row in &t.rows {
            let node_id = t.req_str(row, c_id)?.to_string();
            if index.insert(node_id.clone(), graph.nodes.len()).is_some() {
                return Err(t.err(row, "node_id", format!("node `{node_id}` appears twice")));
            }
            let gallery = t.str(row, cg).map(str::to_string);
            if let Some(g) = &gallery
                && !galleries.is_empty()
                && !galleries.iter().any(|x| &x.gallery == g)
            {
                return Err(t.err(
                    row,
                    "gallery",
                    format!("gallery `{g}` is not in galleries.csv"),
                ));
            }
            let position = [
                t.req_f64(row, cx)?,
                t.req_f64(row, cy)?,
                t.f64(row, cz)?.unwrap_or(0.0),
            ];
            graph.nodes.push(Node {
                node_id,
                position,
                gallery,
            });
        }
        if edges_path.exists() {
            let t = Table::read(&edges_path)?;
            let (cf, ct) = (t.required("from")?, t.required("to")?);
            for row in &t.rows {
                let mut ends = [0usize; 2];
                for (end, col) in ends.iter_mut().zip([cf, ct]) {
                    let id = t.req_str(row, col)?;
                    *end = *index.get(id).ok_or_else(|| {
                        t.err(row, col.name, format!("no node `{id}` in nodes.csv"))
                    })?;
                }
                graph.edges.push((ends[0], ends[1]));
            }
        }
        return Ok(Some(graph));
    }
    if edges_path.exists() {
        return Err(FormatError::invalid(
            Location::file(&edges_path),
            "edges.csv needs nodes.csv beside it",
        ));
    }
    if g2o_path.exists() {
        let text = std::fs::read_to_string(&g2o_path).map_err(|e| FormatError::io(&g2o_path, e))?;
        let g2o = parse_g2o(&g2o_path, &text)?;
        warnings.extend(g2o.warnings.iter().cloned());
        return Ok(Some(g2o.to_pose_graph(galleries)));
    }
    Ok(None)
}
