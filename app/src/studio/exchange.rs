//! The studio's exchanges with other tools that need no background job: GeoJSON and
//! g2o written from what the studio holds, and a g2o pose graph read to draw on the
//! canvas. Each says what it did, or why not, as a notification.

use super::Studio;
use std::path::Path;

impl Studio {
    /// Anchors, nodes, edges, access points and the current run's results as GeoJSON,
    /// one file of each kind into `dir`.
    pub fn export_geojson(&mut self, dir: &Path) {
        let Some(survey) = &self.survey else {
            return;
        };
        let results = self
            .current_run
            .and_then(|i| self.project.runs.get(i))
            .map(|r| r.results.clone())
            .unwrap_or_default();
        // The levels the map draws with, solved with the poses.
        let layers = timtam_core::export::geojson_layers(
            survey,
            &self.project.editable.anchors,
            &results,
            &self.gallery_levels,
        );
        match timtam_core::export::write_geojson(dir, &layers) {
            Ok(paths) => self.notify(format!(
                "wrote {} GeoJSON layers ({}) in {}",
                paths.len(),
                layers.iter().map(|l| l.name).collect::<Vec<_>>().join(", "),
                dir.display()
            )),
            Err(e) => self.notify_error(format!("GeoJSON export: {e}")),
        }
    }

    /// The anchored trajectory and the pose graph as g2o files in `dir`.
    pub fn export_g2o(&mut self, dir: &Path) {
        let (Some(survey), Some(poses)) = (&self.survey, &self.poses) else {
            self.notify_error("g2o export: the reference poses are not solved yet".into());
            return;
        };
        let noise = timtam_core::anchors::AdjustmentNoise::default();
        match timtam_core::export::write_g2o(dir, survey, poses, &noise) {
            Ok(written) => self.notify(format!(
                "wrote trajectory.g2o ({} vertices, ids in trajectory_vertices.csv){} in {}",
                written.trajectory_vertices,
                if written.pose_graph {
                    " and pose_graph.g2o (nodes in pose_graph_vertices.csv)"
                } else {
                    ""
                },
                dir.display()
            )),
            Err(e) => self.notify_error(format!("g2o export: {e}")),
        }
    }

    /// Reads a g2o pose graph (2-D or 3-D) and shows it on the canvas.
    pub fn import_g2o(&mut self, path: &Path) {
        let parsed = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|t| timtam_core::survey::parse_g2o(path, &t).map_err(|e| e.to_string()));
        match parsed {
            Ok(g) => {
                for w in &g.warnings {
                    self.survey_problems.push(format!("g2o: {w}"));
                }
                let graph = g.to_pose_graph(&[]);
                self.notify(format!(
                    "imported {}: {} vertices, {} edges",
                    path.display(),
                    graph.nodes.len(),
                    graph.edges.len()
                ));
                self.imported_graph = Some((path.to_path_buf(), graph));
                self.overlays.imported = true;
            }
            Err(e) => self.notify_error(format!("g2o import: {e}")),
        }
    }
}
