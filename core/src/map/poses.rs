//! `reference_poses.csv` read back from a map folder: every placed reference frame's
//! `world_from_vehicle`, and for maps of several runs the run it belongs to (the
//! `run` column, counting from 0).

use super::Map;
use crate::error::Result;
use crate::geometry::Pose2;
use crate::survey::table::Table;
use std::path::PathBuf;

/// One row of `reference_poses.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct MapPose {
    pub frame_id: String,
    /// Index into the map's runs (0 for a map of one survey).
    pub run: usize,
    pub world_from_vehicle: Pose2,
}

impl Map {
    /// The map's reference poses, in the file's (route) order.
    pub fn reference_poses(&self) -> Result<Vec<MapPose>> {
        let t = Table::read(&self.dir.join("reference_poses.csv"))?;
        let (cf, cx, cy, ct, cr) = (
            t.required("frame_id")?,
            t.required("x")?,
            t.required("y")?,
            t.required("theta")?,
            t.col("run"),
        );
        let runs = self.manifest.runs.len().max(1);
        let mut out = Vec::with_capacity(t.rows.len());
        for row in &t.rows {
            let run = match t.str(row, cr) {
                None => 0,
                Some(s) => match s.parse::<usize>() {
                    Ok(k) if k < runs => k,
                    _ => {
                        return Err(t.err(
                            row,
                            "run",
                            format!(
                                "`{}` is not a run of this map (0 to {})",
                                crate::error::shorten(s, 20),
                                runs - 1
                            ),
                        ));
                    }
                },
            };
            out.push(MapPose {
                frame_id: t.req_str(row, cf)?.to_string(),
                run,
                world_from_vehicle: Pose2::new(
                    t.req_f64(row, cx)?,
                    t.req_f64(row, cy)?,
                    t.req_f64(row, ct)?,
                ),
            });
        }
        Ok(out)
    }

    /// The survey folders the map was built from, one per run, as `map.json` names
    /// them (relative names are taken from the current folder, as they were given).
    pub fn survey_paths(&self) -> Vec<PathBuf> {
        if self.manifest.runs.is_empty() {
            vec![PathBuf::from(&self.manifest.survey)]
        } else {
            self.manifest
                .runs
                .iter()
                .map(|r| PathBuf::from(&r.survey))
                .collect()
        }
    }
}
