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

    /// The first survey's frames' poses in the map (one per frame of it, `None` where
    /// a frame has no reference pose): what its galleries' levels are found from.
    fn first_survey_poses(&self) -> Vec<Option<Pose2>> {
        let Some(survey) = self.surveys.first() else {
            return Vec::new();
        };
        let by_id: std::collections::HashMap<&str, Pose2> = self
            .poses
            .iter()
            .zip(&self.runs)
            .filter(|(_, r)| **r == 0)
            .map(|(p, _)| (p.frame_id.as_str(), p.world_from_vehicle))
            .collect();
        survey
            .frames
            .iter()
            .map(|f| by_id.get(f.frame_id.as_str()).copied())
            .collect()
    }
}

/// The gallery's half-width on each level of `poses`: half the widest gallery the
/// level's frames drove ([`crate::survey::gallery_levels`] from `world_from_vehicle`,
/// one per frame of `survey`), else half the survey's widest gallery, else
/// [`DEFAULT_HALF_WIDTH_M`]; `given` in place of all of them where set.
struct HalfWidths {
    by_level: Vec<(Option<String>, f64)>,
    otherwise: f64,
}

impl HalfWidths {
    fn of(
        survey: Option<&SurveyData>,
        world_from_vehicle: &[Option<Pose2>],
        poses: &[PlacedPose],
        given: Option<f64>,
    ) -> HalfWidths {
        let mut by_level: Vec<(Option<String>, f64)> = Vec::new();
        let (Some(survey), None) = (survey, given) else {
            return HalfWidths {
                by_level,
                otherwise: given.unwrap_or(DEFAULT_HALF_WIDTH_M),
            };
        };
        let of_level = crate::survey::gallery_levels(survey, world_from_vehicle);
        let widest = |filter: &dyn Fn(&str) -> bool| {
            survey
                .galleries
                .iter()
                .filter(|g| filter(&g.gallery))
                .map(|g| g.width_m / 2.0)
                .fold(None, |m: Option<f64>, w| Some(m.map_or(w, |m| m.max(w))))
        };
        let otherwise = widest(&|_| true).unwrap_or(DEFAULT_HALF_WIDTH_M);
        for p in poses {
            if !by_level.iter().any(|(l, _)| *l == p.level) {
                let w = widest(&|g| of_level.get(g).is_some_and(|l| *l == p.level))
                    .unwrap_or(otherwise);
                by_level.push((p.level.clone(), w));
            }
        }
        HalfWidths {
            by_level,
            otherwise,
        }
    }

    fn get(&self, level: Option<&str>) -> f64 {
        self.by_level
            .iter()
            .find(|(l, _)| l.as_deref() == level)
            .map_or(self.otherwise, |(_, w)| *w)
    }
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
    let widths = HalfWidths::of(Some(survey), world_from_vehicle, &poses, None);
    check_against_plan(plan, grid, &poses, None, &|l| widths.get(l))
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
    let widths = HalfWidths::of(
        route.surveys.first().map(|s| &s.data),
        &route.first_survey_poses(),
        &route.poses,
        half_width_m,
    );
    Ok(check_against_plan(
        plan,
        map.manifest.grid.as_ref(),
        &route.poses,
        queries.as_deref(),
        &|l| widths.get(l),
    ))
}
