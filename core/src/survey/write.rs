//! Writing a survey: `survey.json` and every table (`frames.csv`, `anchors.csv`, the
//! Wi-Fi and pose-graph files), each file atomically; images are the caller's.

use super::table::{num, write_csv};
use super::{PoseGraph, SurveyData, manifest_to_json};
use crate::error::{FormatError, Location, Result};
use crate::geometry::Pose2;
use std::path::Path;

impl SurveyData {
    /// Writes the survey's manifest and tables into `root` (images are the caller's).
    /// Optional files are written only when they have content.
    pub fn write(&self, root: &Path) -> Result<()> {
        crate::io::create_dir_all(root)?;
        let json = manifest_to_json(&self.manifest);
        let path = root.join("survey.json");
        let text = serde_json::to_string_pretty(&json).map_err(|e| {
            FormatError::invalid(
                Location::file(&path),
                format!("cannot serialise the manifest: {e}"),
            )
        })? + "\n";
        crate::io::write_atomic(&path, text.as_bytes())?;
        self.write_frames(&root.join("frames.csv"))?;
        if !self.anchors.is_empty() {
            write_csv(
                &root.join("anchors.csv"),
                &["frame_id", "x", "y", "theta"],
                self.anchors.iter().map(|a| {
                    vec![
                        a.frame_id.clone(),
                        a.pose.x.to_string(),
                        a.pose.y.to_string(),
                        num(a.pose.theta),
                    ]
                }),
            )?;
        }
        if !self.galleries.is_empty() {
            write_csv(
                &root.join("galleries.csv"),
                &["gallery", "z_min", "z_max", "width_m"],
                self.galleries.iter().map(|g| {
                    vec![
                        g.gallery.clone(),
                        g.z_min.to_string(),
                        g.z_max.to_string(),
                        g.width_m.to_string(),
                    ]
                }),
            )?;
        }
        if !self.access_points.is_empty() {
            write_csv(
                &root.join("access_points.csv"),
                &[
                    "bssid",
                    "x",
                    "y",
                    "z",
                    "normal_x",
                    "normal_y",
                    "gallery",
                    "rssi_d0_dbm",
                    "eta",
                ],
                self.access_points.iter().map(|a| {
                    let mut row: Vec<String> = vec![a.bssid.clone()];
                    row.extend(
                        a.position
                            .iter()
                            .chain(a.normal.iter())
                            .map(|v| v.to_string()),
                    );
                    row.extend([a.gallery.clone(), num(a.rssi_d0_dbm), num(a.eta)]);
                    row
                }),
            )?;
        }
        if !self.scans.is_empty() {
            let rows = self.scans.iter().flat_map(|s| {
                s.readings.iter().map(move |r| {
                    let gt = s.gt.map(|g| g.map(Some)).unwrap_or([None; 3]);
                    vec![
                        s.time_s.to_string(),
                        r.bssid.clone(),
                        r.rssi_dbm.to_string(),
                        num(gt[0]),
                        num(gt[1]),
                        num(gt[2]),
                    ]
                })
            });
            write_csv(
                &root.join("rssi.csv"),
                &["time_s", "bssid", "rssi_dbm", "gt_x", "gt_y", "gt_z"],
                rows,
            )?;
        }
        if let Some(graph) = &self.graph {
            graph.write_csv(root)?;
        }
        if !self.markers.is_empty() {
            super::markers::write_markers(&root.join("markers.csv"), &self.markers)?;
        }
        if !self.control.is_empty() {
            super::control::write_control(&root.join("control.csv"), &self.control)?;
        }
        self.write_curation(root)
    }

    /// Writes `exclusions.csv` and `masks.geojson` (atomically); an empty list removes
    /// its file, so the files on disk are what the survey holds.
    pub fn write_curation(&self, root: &Path) -> Result<()> {
        let path = root.join("exclusions.csv");
        if self.exclusions.is_empty() {
            remove_if_present(&path)?;
        } else {
            super::curation::write_exclusions(&path, &self.exclusions)?;
        }
        let path = root.join("masks.geojson");
        if self.masks.is_empty() {
            remove_if_present(&path)?;
        } else {
            let doc = super::curation::masks_to_geojson(&self.masks);
            let text = serde_json::to_string_pretty(&doc).map_err(|e| {
                FormatError::invalid(Location::file(&path), format!("cannot serialise: {e}"))
            })? + "\n";
            crate::io::write_atomic(&path, text.as_bytes())?;
        }
        Ok(())
    }

    fn write_frames(&self, path: &Path) -> Result<()> {
        let header = [
            "frame_id",
            "time_s",
            "camera",
            "image",
            "role",
            "level",
            "odom_x",
            "odom_y",
            "odom_theta",
            "x",
            "y",
            "theta",
            "coarse_x",
            "coarse_y",
            "coarse_theta",
            "coarse_sigma_axial_m",
            "coarse_sigma_traverse_m",
            "coarse_sigma_theta_rad",
            "gt_x",
            "gt_y",
            "gt_theta",
        ];
        let pose_cells = |p: Option<Pose2>| -> [String; 3] {
            match p {
                Some(p) => [p.x.to_string(), p.y.to_string(), p.theta.to_string()],
                None => Default::default(),
            }
        };
        let rows = self.frames.iter().map(|f| {
            let mut row = vec![
                f.frame_id.clone(),
                f.time_s.to_string(),
                self.manifest.cameras[f.camera].id.clone(),
                f.image.clone(),
                f.role.as_str().to_string(),
                f.level.clone().unwrap_or_default(),
            ];
            row.extend(pose_cells(f.odom));
            match f.surveyed {
                Some(a) => row.extend([a.x.to_string(), a.y.to_string(), num(a.theta)]),
                None => row.extend([String::new(), String::new(), String::new()]),
            }
            row.extend(pose_cells(f.coarse));
            match f.coarse_sigma {
                Some(s) => row.extend([
                    s.axial_m.to_string(),
                    s.traverse_m.to_string(),
                    s.theta_rad.to_string(),
                ]),
                None => row.extend([String::new(), String::new(), String::new()]),
            }
            row.extend(pose_cells(f.gt));
            row
        });
        write_csv(path, &header, rows)
    }
}

fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(FormatError::io(path, e)),
        _ => Ok(()),
    }
}

impl PoseGraph {
    /// Writes the graph as a survey's `nodes.csv` and `edges.csv` in `root`.
    pub fn write_csv(&self, root: &Path) -> Result<()> {
        write_csv(
            &root.join("nodes.csv"),
            &["node_id", "x", "y", "z", "gallery"],
            self.nodes.iter().map(|n| {
                let mut row = vec![n.node_id.clone()];
                row.extend(n.position.iter().map(|v| v.to_string()));
                row.push(n.gallery.clone().unwrap_or_default());
                row
            }),
        )?;
        write_csv(
            &root.join("edges.csv"),
            &["from", "to"],
            self.edges.iter().filter_map(|&(a, b)| {
                Some(vec![
                    self.nodes.get(a)?.node_id.clone(),
                    self.nodes.get(b)?.node_id.clone(),
                ])
            }),
        )
    }
}
