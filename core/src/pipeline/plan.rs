//! A built map against the mine plan (`timtam plan-check`, spec 4.9 v3): the map's
//! reference poses with their levels and the gallery's half-width, read back from the
//! map folder and the surveys it names, measured by [`crate::plan::check`].

use super::QueryResult;
use crate::error::Result;
use crate::geometry::Pose2;
use crate::map::Map;
use crate::plan::{PlacedPose, Plan, PlanCheck, check_against_plan};
use crate::survey::{ImageCheck, Survey, SurveyData};

/// The half-width of a gallery where the survey gives no `galleries.csv`: a 5 m drift.
pub const DEFAULT_HALF_WIDTH_M: f64 = 2.5;

/// A map's route: its reference poses in order, each with its level, and the surveys
/// they come from (one per run).
pub struct MapRoute {
    pub poses: Vec<PlacedPose>,
    /// Each pose's run (index into `surveys`).
    pub runs: Vec<usize>,
    pub surveys: Vec<Survey>,
}

impl MapRoute {
    /// Reads `reference_poses.csv` and the surveys `map.json` names (their images are
    /// not opened). A pose whose frame its survey does not list keeps no level.
    pub fn of_map(map: &Map) -> Result<MapRoute> {
        let surveys = map
            .survey_paths()
            .iter()
            .map(|p| Survey::load_with(p, ImageCheck::None))
            .collect::<Result<Vec<Survey>>>()?;
        let levels: Vec<std::collections::HashMap<&str, &Option<String>>> = surveys
            .iter()
            .map(|s| {
                s.frames
                    .iter()
                    .map(|f| (f.frame_id.as_str(), &f.level))
                    .collect()
            })
            .collect();
        let mut poses = Vec::new();
        let mut runs = Vec::new();
        for p in map.reference_poses()? {
            let level = levels
                .get(p.run)
                .and_then(|l| l.get(p.frame_id.as_str()))
                .and_then(|l| (*l).clone());
            runs.push(p.run);
            poses.push(PlacedPose {
                frame_id: p.frame_id,
                level,
                world_from_vehicle: p.world_from_vehicle,
            });
        }
        Ok(MapRoute {
            poses,
            runs,
            surveys,
        })
    }

    /// Half the width of the gallery `level` drives ([`gallery_half_width_m`] of the
    /// first survey, with the first run's poses).
    pub fn half_width_m(&self, level: Option<&str>) -> f64 {
        let Some(survey) = self.surveys.first() else {
            return DEFAULT_HALF_WIDTH_M;
        };
        let by_id: std::collections::HashMap<&str, Pose2> = self
            .poses
            .iter()
            .zip(&self.runs)
            .filter(|(_, r)| **r == 0)
            .map(|(p, _)| (p.frame_id.as_str(), p.world_from_vehicle))
            .collect();
        let placed: Vec<Option<Pose2>> = survey
            .frames
            .iter()
            .map(|f| by_id.get(f.frame_id.as_str()).copied())
            .collect();
        gallery_half_width_m(survey, &placed, level)
    }
}

/// Half the width of the widest gallery of `level` (the galleries its frames drove,
/// [`crate::survey::gallery_levels`] from `world_from_vehicle`, one per frame of the
/// survey), else of the survey's widest gallery, else [`DEFAULT_HALF_WIDTH_M`].
pub fn gallery_half_width_m(
    survey: &SurveyData,
    world_from_vehicle: &[Option<Pose2>],
    level: Option<&str>,
) -> f64 {
    let of_level = crate::survey::gallery_levels(survey, world_from_vehicle);
    let widest = |filter: &dyn Fn(&str) -> bool| {
        survey
            .galleries
            .iter()
            .filter(|g| filter(&g.gallery))
            .map(|g| g.width_m / 2.0)
            .fold(None, |m: Option<f64>, w| Some(m.map_or(w, |m| m.max(w))))
    };
    widest(&|g| of_level.get(g).is_some_and(|l| l.as_deref() == level))
        .or_else(|| widest(&|_| true))
        .unwrap_or(DEFAULT_HALF_WIDTH_M)
}

/// A survey's placed reference frames (`world_from_vehicle`, one per frame, as
/// [`crate::anchors::ReferencePoses`] holds them) against the plan, in `grid`: what the
/// studio shows while the poses change.
pub fn check_survey_against_plan(
    survey: &SurveyData,
    world_from_vehicle: &[Option<Pose2>],
    plan: &Plan,
    grid: Option<&crate::plan::GridFit>,
) -> PlanCheck {
    let poses: Vec<PlacedPose> = survey
        .frames
        .iter()
        .zip(world_from_vehicle)
        .filter(|(f, _)| f.role == crate::survey::Role::Reference)
        .filter_map(|(f, p)| {
            Some(PlacedPose {
                frame_id: f.frame_id.clone(),
                level: f.level.clone(),
                world_from_vehicle: (*p)?,
            })
        })
        .collect();
    let mut widths: Vec<(Option<String>, f64)> = Vec::new();
    for p in &poses {
        if !widths.iter().any(|(l, _)| *l == p.level) {
            let w = gallery_half_width_m(survey, world_from_vehicle, p.level.as_deref());
            widths.push((p.level.clone(), w));
        }
    }
    let width_of = |level: Option<&str>| {
        widths
            .iter()
            .find(|(l, _)| l.as_deref() == level)
            .map_or(DEFAULT_HALF_WIDTH_M, |(_, w)| *w)
    };
    check_against_plan(plan, grid, &poses, None, &width_of)
}

/// Measures a map's reference poses (and the applied queries of `results`) against
/// the plan, in the grid `map.json` records. `half_width_m` overrides the galleries'.
pub fn check_map_against_plan(
    map: &Map,
    plan: &Plan,
    results: Option<&[QueryResult]>,
    half_width_m: Option<f64>,
) -> Result<PlanCheck> {
    let route = MapRoute::of_map(map)?;
    let queries: Option<Vec<PlacedPose>> = results.map(|r| {
        r.iter()
            .filter(|q| q.applied)
            .map(|q| PlacedPose {
                frame_id: q.frame_id.clone(),
                level: q.level.clone(),
                world_from_vehicle: q.final_pose,
            })
            .collect()
    });
    // Half-widths per level, worked out once.
    let mut widths: Vec<(Option<String>, f64)> = Vec::new();
    for p in &route.poses {
        if !widths.iter().any(|(l, _)| *l == p.level) {
            let w = half_width_m.unwrap_or_else(|| route.half_width_m(p.level.as_deref()));
            widths.push((p.level.clone(), w));
        }
    }
    let width_of = |level: Option<&str>| {
        widths
            .iter()
            .find(|(l, _)| l.as_deref() == level)
            .map_or(half_width_m.unwrap_or(DEFAULT_HALF_WIDTH_M), |(_, w)| *w)
    };
    Ok(check_against_plan(
        plan,
        map.manifest.grid.as_ref(),
        &route.poses,
        queries.as_deref(),
        &width_of,
    ))
}
