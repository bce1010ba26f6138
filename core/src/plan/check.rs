//! `timtam plan-check` (spec 4.9, v3): each placed pose against the nearest centreline
//! of its level, in grid coordinates. The offset is signed, left of the centreline's
//! drawn direction positive; the stretches of the route farther than the gallery's
//! half-width from every centreline are "off the plan".

use super::grid::{GridFit, GridTransform};
use super::{LayerKind, Plan, PlanReport};
use crate::geometry::Pose2;
use serde::Serialize;

pub const PLAN_CHECK_FORMAT: &str = "timtam-plan-check/1";

/// Consecutive poses farther apart than this (metres) are not one stretch of route
/// (a gap, another run): the distance along the route does not grow across them.
pub const ROUTE_GAP_M: f64 = 5.0;

/// A placed pose to check: a reference frame's or an applied query's.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedPose {
    pub frame_id: String,
    pub level: Option<String>,
    pub world_from_vehicle: Pose2,
}

/// Offsets of a set of poses from the centrelines.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct OffsetStats {
    pub frames: usize,
    pub rmse_m: f64,
    pub mean_offset_m: f64,
    pub max_abs_offset_m: f64,
}

impl OffsetStats {
    fn of(offsets: impl Iterator<Item = f64>) -> OffsetStats {
        let (mut n, mut sum, mut sq, mut max) = (0usize, 0.0, 0.0, 0.0f64);
        for o in offsets {
            n += 1;
            sum += o;
            sq += o * o;
            max = max.max(o.abs());
        }
        if n == 0 {
            return OffsetStats::default();
        }
        OffsetStats {
            frames: n,
            rmse_m: (sq / n as f64).sqrt(),
            mean_offset_m: sum / n as f64,
            max_abs_offset_m: max,
        }
    }
}

/// One level's figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LevelCheck {
    pub level: Option<String>,
    #[serde(flatten)]
    pub stats: OffsetStats,
    pub half_width_m: f64,
    /// Its poses with no centreline on the level to measure against.
    pub without_centreline: usize,
}

/// One pose's offset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoseOffset {
    pub frame_id: String,
    pub level: Option<String>,
    /// The pose in the grid.
    pub e: f64,
    pub n: f64,
    /// Distance along the route from its first pose (grid metres).
    pub along_m: f64,
    /// Signed distance to the nearest centreline; `None` without one on its level.
    pub offset_m: Option<f64>,
}

/// A stretch of the route off the plan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OffPlan {
    pub level: Option<String>,
    pub from_frame: String,
    pub to_frame: String,
    pub frames: usize,
    pub from_along_m: f64,
    pub to_along_m: f64,
    pub max_abs_offset_m: f64,
}

/// What `timtam plan-check` measures (its JSON, less the paths the command adds).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlanCheck {
    pub format: &'static str,
    /// The survey-to-grid transform used; `null`: the grid is the survey's frame.
    pub grid: Option<GridFit>,
    pub trajectory: OffsetStats,
    pub levels: Vec<LevelCheck>,
    /// Applied queries' final poses (with `--results`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queries: Option<OffsetStats>,
    pub off_plan: Vec<OffPlan>,
    pub plan: PlanReport,
    /// Every reference pose's offset, in route order.
    pub poses: Vec<PoseOffset>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub query_offsets: Vec<PoseOffset>,
    /// What looks wrong with the check as a whole (a route nowhere near the plan).
    pub warnings: Vec<String>,
}

/// A route whose median distance from the centrelines is beyond this (metres) is not
/// on the plan at all: the plan is in another grid, or the grid is wrong.
pub const FAR_FROM_PLAN_M: f64 = 1000.0;

/// Measures `reference` (in route order) and `queries` against the plan's
/// centrelines. `half_width_m` gives each level's gallery half-width.
pub fn check_against_plan(
    plan: &Plan,
    grid: Option<&GridFit>,
    reference: &[PlacedPose],
    queries: Option<&[PlacedPose]>,
    half_width_m: &dyn Fn(Option<&str>) -> f64,
) -> PlanCheck {
    let transform = grid.map_or(GridTransform::IDENTITY, |g| g.transform);
    let mut indexes: Vec<(Option<String>, SegmentIndex)> = Vec::new();
    let mut offsets_of = |poses: &[PlacedPose]| -> Vec<PoseOffset> {
        let mut along = 0.0;
        let mut last: Option<(&Option<String>, [f64; 2])> = None;
        poses
            .iter()
            .map(|p| {
                let [e, n] = transform.grid_from_survey(p.world_from_vehicle.translation());
                if let Some((level, [le, ln])) = last {
                    let step = (e - le).hypot(n - ln);
                    if *level == p.level && step <= ROUTE_GAP_M {
                        along += step;
                    }
                }
                last = Some((&p.level, [e, n]));
                let at = match indexes.iter().position(|(l, _)| *l == p.level) {
                    Some(i) => i,
                    None => {
                        let index = SegmentIndex::new(
                            plan.lines_for(LayerKind::Centreline, p.level.as_deref())
                                .map(|l| l.points_in_grid.as_slice()),
                        );
                        indexes.push((p.level.clone(), index));
                        indexes.len() - 1
                    }
                };
                PoseOffset {
                    frame_id: p.frame_id.clone(),
                    level: p.level.clone(),
                    e,
                    n,
                    along_m: along,
                    offset_m: indexes[at].1.signed_distance([e, n]),
                }
            })
            .collect()
    };
    let poses = offsets_of(reference);
    let query_offsets = queries.map(&mut offsets_of).unwrap_or_default();
    let mut level_names: Vec<Option<String>> = Vec::new();
    for p in &poses {
        if !level_names.contains(&p.level) {
            level_names.push(p.level.clone());
        }
    }
    let levels = level_names
        .into_iter()
        .map(|level| {
            let on: Vec<&PoseOffset> = poses.iter().filter(|p| p.level == level).collect();
            LevelCheck {
                stats: OffsetStats::of(on.iter().filter_map(|p| p.offset_m)),
                half_width_m: half_width_m(level.as_deref()),
                without_centreline: on.iter().filter(|p| p.offset_m.is_none()).count(),
                level,
            }
        })
        .collect();
    let mut off_plan: Vec<OffPlan> = Vec::new();
    let mut open: Option<OffPlan> = None;
    for p in &poses {
        let limit = half_width_m(p.level.as_deref());
        let off = p.offset_m.filter(|o| o.abs() > limit);
        match (off, open.as_mut()) {
            (Some(o), Some(s)) if s.level == p.level => {
                s.to_frame.clone_from(&p.frame_id);
                s.frames += 1;
                s.to_along_m = p.along_m;
                s.max_abs_offset_m = s.max_abs_offset_m.max(o.abs());
            }
            (Some(o), _) => {
                off_plan.extend(open.take());
                open = Some(OffPlan {
                    level: p.level.clone(),
                    from_frame: p.frame_id.clone(),
                    to_frame: p.frame_id.clone(),
                    frames: 1,
                    from_along_m: p.along_m,
                    to_along_m: p.along_m,
                    max_abs_offset_m: o.abs(),
                });
            }
            (None, _) => off_plan.extend(open.take()),
        }
    }
    off_plan.extend(open);
    let mut warnings = Vec::new();
    let mut distances: Vec<f64> = poses
        .iter()
        .filter_map(|p| p.offset_m.map(f64::abs))
        .collect();
    if !distances.is_empty() {
        distances.sort_by(f64::total_cmp);
        let median = distances[distances.len() / 2];
        if median > FAR_FROM_PLAN_M {
            warnings.push(format!(
                "the route lies a median {:.1} km from the plan's centrelines: the plan is in \
                 another grid, or the survey's control.csv is missing or wrong",
                median / 1000.0
            ));
        }
    }
    PlanCheck {
        warnings,
        format: PLAN_CHECK_FORMAT,
        grid: grid.cloned(),
        trajectory: OffsetStats::of(poses.iter().filter_map(|p| p.offset_m)),
        levels,
        queries: queries.map(|_| OffsetStats::of(query_offsets.iter().filter_map(|p| p.offset_m))),
        off_plan,
        plan: plan.report.clone(),
        poses,
        query_offsets,
    }
}

/// Writes the offset along the route as a PNG: one colour per level, the gallery's
/// half-width either side dashed.
pub fn plot_offsets(path: &std::path::Path, check: &PlanCheck) -> crate::error::Result<()> {
    let mut series: Vec<(String, Vec<[f64; 2]>)> = Vec::new();
    for p in &check.poses {
        let Some(o) = p.offset_m else { continue };
        let name = p.level.clone().unwrap_or_else(|| "route".into());
        match series.iter_mut().find(|(n, _)| *n == name) {
            Some((_, points)) => points.push([p.along_m, o]),
            None => series.push((name, vec![[p.along_m, o]])),
        }
    }
    let half_width = check
        .levels
        .iter()
        .map(|l| l.half_width_m)
        .fold(0.0f64, f64::max);
    crate::plots::offset_along_route(
        path,
        &format!(
            "OFFSET FROM THE CENTRELINE: RMSE {:.3} M",
            check.trajectory.rmse_m
        ),
        &series,
        half_width,
    )
}

/// Centreline segments in square cells, for the nearest segment of a point.
struct SegmentIndex {
    segments: Vec<([f64; 2], [f64; 2])>,
    origin: [f64; 2],
    cell_m: f64,
    columns: usize,
    rows: usize,
    /// Per cell, the segments its square touches (by bounding box).
    cells: Vec<Vec<u32>>,
}

/// The index has at most this many cells, and at most this many entries in them.
const MAX_CELLS: usize = 1 << 20;
const MAX_ENTRIES: usize = 1 << 24;

impl SegmentIndex {
    fn new<'a>(lines: impl Iterator<Item = &'a [[f64; 2]]>) -> SegmentIndex {
        let mut segments = Vec::new();
        for line in lines {
            for w in line.windows(2) {
                if w[0] != w[1] {
                    segments.push((w[0], w[1]));
                }
            }
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (a, b) in &segments {
            for p in [a, b] {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        if segments.is_empty() {
            return SegmentIndex {
                segments,
                origin: [0.0; 2],
                cell_m: 1.0,
                columns: 0,
                rows: 0,
                cells: Vec::new(),
            };
        }
        let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
        let mut cell_m = (span / (MAX_CELLS as f64).sqrt()).max(5.0);
        // The cells each segment's box covers, at a cell size: coarser cells until the
        // entries fit MAX_ENTRIES (long diagonal lines over a fine grid would not).
        let boxes = |cell_m: f64| {
            let columns = ((hi[0] - lo[0]) / cell_m) as usize + 1;
            let rows = ((hi[1] - lo[1]) / cell_m) as usize + 1;
            let cell_of = move |v: f64, o: f64, n: usize| (((v - o) / cell_m) as usize).min(n - 1);
            let ranges: Vec<[usize; 4]> = segments
                .iter()
                .map(|(a, b)| {
                    [
                        cell_of(a[0].min(b[0]), lo[0], columns),
                        cell_of(a[0].max(b[0]), lo[0], columns),
                        cell_of(a[1].min(b[1]), lo[1], rows),
                        cell_of(a[1].max(b[1]), lo[1], rows),
                    ]
                })
                .collect();
            (columns, rows, ranges)
        };
        let (mut columns, mut rows, mut ranges) = boxes(cell_m);
        while ranges
            .iter()
            .map(|r| (r[1] - r[0] + 1) * (r[3] - r[2] + 1))
            .sum::<usize>()
            > MAX_ENTRIES
            && columns * rows > 1
        {
            cell_m *= 2.0;
            (columns, rows, ranges) = boxes(cell_m);
        }
        let mut cells: Vec<Vec<u32>> = vec![Vec::new(); columns * rows];
        for (i, [c0, c1, r0, r1]) in ranges.into_iter().enumerate() {
            for r in r0..=r1 {
                for c in c0..=c1 {
                    cells[r * columns + c].push(i as u32);
                }
            }
        }
        SegmentIndex {
            segments,
            origin: lo,
            cell_m,
            columns,
            rows,
            cells,
        }
    }

    /// The signed distance from `p` to the nearest segment (left positive).
    fn signed_distance(&self, p: [f64; 2]) -> Option<f64> {
        if self.segments.is_empty() {
            return None;
        }
        let (cx, cy) = (
            ((p[0] - self.origin[0]) / self.cell_m).floor() as i64,
            ((p[1] - self.origin[1]) / self.cell_m).floor() as i64,
        );
        let (cols, rows) = (self.columns as i64, self.rows as i64);
        // The first ring that can hold a cell of the grid.
        let outside = [(-cx).max(cx - (cols - 1)), (-cy).max(cy - (rows - 1))];
        let first = outside[0].max(outside[1]).max(0);
        let last = (cx.abs() + cols).max(cy.abs() + rows);
        let mut best: Option<(f64, f64)> = None;
        for r in first..=last {
            let mut visit = |c: i64, q: i64| {
                if c < 0 || q < 0 || c >= cols || q >= rows {
                    return;
                }
                for &i in &self.cells[(q * cols + c) as usize] {
                    let (a, b) = self.segments[i as usize];
                    let (d, s) = distance_to_segment(p, a, b);
                    if best.is_none_or(|(bd, _)| d < bd) {
                        best = Some((d, s));
                    }
                }
            };
            for q in (cy - r).max(0)..=(cy + r).min(rows - 1) {
                if q == cy - r || q == cy + r {
                    for c in (cx - r).max(0)..=(cx + r).min(cols - 1) {
                        visit(c, q);
                    }
                } else {
                    visit(cx - r, q);
                    visit(cx + r, q);
                }
            }
            // Cells beyond ring r lie at least r cells from p.
            if let Some((d, _)) = best
                && d <= r as f64 * self.cell_m
            {
                break;
            }
        }
        best.map(|(d, s)| s * d)
    }
}

/// The distance from `p` to the segment `a`–`b`, and the side `p` is on (+1 left of
/// `a → b`, −1 right).
fn distance_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (px, py) = (p[0] - a[0], p[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        ((px * dx + py * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ex, ey) = (px - t * dx, py - t * dy);
    let side = if dx * py - dy * px >= 0.0 { 1.0 } else { -1.0 };
    (ex.hypot(ey), side)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{PlanLayer, PlanLine};

    type Drawn<'a> = (LayerKind, Option<&'a str>, Vec<[f64; 2]>);

    fn plan(lines: Vec<Drawn>) -> Plan {
        let mut plan = Plan::default();
        for (i, (kind, level, points)) in lines.into_iter().enumerate() {
            plan.layers.push(PlanLayer {
                name: format!("L{i}"),
                kind,
                level: level.map(str::to_string),
                lines: 1,
            });
            plan.lines.push(PlanLine {
                layer: i,
                points_in_grid: points,
            });
        }
        plan
    }

    fn pose(id: &str, level: Option<&str>, x: f64, y: f64) -> PlacedPose {
        PlacedPose {
            frame_id: id.into(),
            level: level.map(str::to_string),
            world_from_vehicle: Pose2::new(x, y, 0.0),
        }
    }

    #[test]
    fn offsets_are_signed_per_level_and_off_plan_stretches_found() {
        let p = plan(vec![
            (
                LayerKind::Centreline,
                Some("L1"),
                vec![[0.0, 0.0], [100.0, 0.0]],
            ),
            (LayerKind::Wall, None, vec![[0.0, 0.3], [100.0, 0.3]]),
            (
                LayerKind::Centreline,
                Some("L2"),
                vec![[0.0, 50.0], [0.0, 150.0]],
            ),
        ]);
        let mut route: Vec<PlacedPose> = (0..20)
            .map(|i| pose(&format!("a{i}"), Some("L1"), i as f64, 0.1))
            .collect();
        route[7].world_from_vehicle.y = -3.2;
        route[8].world_from_vehicle.y = -3.4;
        route.push(pose("b0", Some("L2"), 0.2, 60.0));
        route.push(pose("c0", Some("L3"), 0.0, 0.0));
        let check = check_against_plan(&p, None, &route, None, &|_| 2.5);
        let l1 = &check.levels[0];
        assert_eq!((l1.stats.frames, l1.without_centreline), (20, 0));
        assert!((l1.stats.max_abs_offset_m - 3.4).abs() < 1e-12);
        assert!(check.poses[0].offset_m.unwrap() > 0.0 && check.poses[7].offset_m.unwrap() < 0.0);
        // Right of a centreline drawn northwards is east: negative.
        assert!((check.poses[20].offset_m.unwrap() + 0.2).abs() < 1e-12);
        assert_eq!(check.levels[2].without_centreline, 1);
        assert_eq!(check.off_plan.len(), 1);
        let s = &check.off_plan[0];
        assert_eq!(
            (s.from_frame.as_str(), s.to_frame.as_str(), s.frames),
            ("a7", "a8", 2)
        );
        let expected_rmse = ((18.0 * 0.01 + 3.2f64.powi(2) + 3.4f64.powi(2) + 0.04) / 21.0).sqrt();
        assert!((check.trajectory.rmse_m - expected_rmse).abs() < 1e-12);
        assert!(check.poses[19].along_m > 18.0);
        assert!(check.warnings.is_empty());
        // The same plan read in a seven-digit grid without the grid: a warning.
        let far: Vec<PlacedPose> = route
            .iter()
            .map(|p| PlacedPose {
                world_from_vehicle: Pose2::new(
                    p.world_from_vehicle.x + 500_000.0,
                    p.world_from_vehicle.y,
                    0.0,
                ),
                ..p.clone()
            })
            .collect();
        let check = check_against_plan(&p, None, &far, None, &|_| 2.5);
        assert!(
            check.warnings[0].contains("control.csv"),
            "{:?}",
            check.warnings
        );
    }

    #[test]
    fn the_index_finds_the_nearest_segment_as_brute_force_does() {
        let mut rng = crate::rng::Rng::new(5);
        let mut line = vec![[500_000.0, 7_000_000.0]];
        for _ in 0..400 {
            let last = *line.last().unwrap();
            line.push([
                last[0] + rng.range(0.0, 8.0),
                last[1] + rng.range(-6.0, 6.0),
            ]);
        }
        let index = SegmentIndex::new([line.as_slice()].into_iter());
        // Lines crossing the whole extent many times over: the cells coarsen, the
        // distances stay exact.
        let crossing: Vec<[f64; 2]> = (0..2000)
            .map(|i| {
                let (x0, y0) = (500_000.0, 7_000_000.0);
                if i % 2 == 0 {
                    [x0, y0 - 300.0]
                } else {
                    [x0 + 3300.0, y0 + 300.0]
                }
            })
            .collect();
        let dense = SegmentIndex::new([crossing.as_slice()].into_iter());
        assert!(dense.cells.iter().map(Vec::len).sum::<usize>() <= MAX_ENTRIES);
        let p = [501_000.0, 7_000_010.0];
        let brute = crossing
            .windows(2)
            .map(|w| distance_to_segment(p, w[0], w[1]).0)
            .fold(f64::INFINITY, f64::min);
        assert!((dense.signed_distance(p).unwrap().abs() - brute).abs() < 1e-9);
        for k in 0..300 {
            let p = if k == 0 {
                [0.0, 0.0]
            } else {
                [
                    500_000.0 + rng.range(-50.0, 3300.0),
                    7_000_000.0 + rng.range(-300.0, 300.0),
                ]
            };
            let brute = line
                .windows(2)
                .map(|w| distance_to_segment(p, w[0], w[1]).0)
                .fold(f64::INFINITY, f64::min);
            let got = index.signed_distance(p).unwrap().abs();
            assert!((got - brute).abs() < 1e-9, "{p:?}: {got} vs {brute}");
        }
    }
}
