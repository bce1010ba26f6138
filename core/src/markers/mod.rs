//! Fiducial markers as anchors (spec 4.8): every reference frame that sees a surveyed
//! tag of `markers.csv` whole becomes an anchor, with no one clicking. `detect` finds
//! and decodes the tags in the raw frames; this module turns each sighting into the
//! vehicle pose it implies, corrects the tag's height from its apparent size, and
//! leaves out what does not fit: ids not surveyed, poor fits, and markers that disagree
//! with the odometry, the images and the other anchors (a marker knocked off or moved).

mod components;
pub mod detect;
pub(crate) mod solve;
pub mod tag36h11;

pub use detect::{Detection, DetectorSettings, detect};

use crate::camera::Camera;
use crate::geometry::{Pose2, wrap_angle};
use crate::survey::{Anchor, AnchorPose, Marker, Role, Survey};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// One tag seen whole in one reference frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Sighting {
    /// Index into the survey's frames.
    pub frame: usize,
    pub frame_id: String,
    pub detection: Detection,
}

/// What became of a surveyed marker.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum MarkerStatus {
    /// Its sightings anchor the map.
    Used,
    /// No reference frame saw it whole.
    NotSeen,
    /// A reviewer left it out.
    Rejected,
    /// Its sightings disagree with the map the rest gives (odometry, registrations and
    /// the other anchors) by more than the tolerance: knocked off, moved, or surveyed
    /// wrong. Left out.
    Inconsistent { offset_m: f64, heading_deg: f64 },
}

/// A surveyed marker and what its sightings said.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MarkerReport {
    pub marker_id: u32,
    pub level: Option<String>,
    /// The frames that saw it whole.
    pub frames: Vec<String>,
    #[serde(flatten)]
    pub status: MarkerStatus,
    /// The tag's height above the nominal ceiling plane its apparent size gives, metres.
    pub height_offset_m: Option<f64>,
    /// Median distance between the poses its sightings imply and the solved poses, mm,
    /// each sighting weighted as its anchor is (after the solve; for a marker left out,
    /// the poses solved without it).
    pub residual_mm: Option<f64>,
    /// The same for heading, degrees.
    pub residual_deg: Option<f64>,
}

/// A tag seen that is not in `markers.csv`, or a sighting left out.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SightingProblem {
    pub marker_id: u32,
    pub frame_id: String,
    pub reason: String,
}

/// Everything the markers did in one solve: for the build report, `map.json` and the
/// studio.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct MarkerSummary {
    pub markers: Vec<MarkerReport>,
    pub problems: Vec<SightingProblem>,
    /// Reference frames on a level with surveyed markers, those searched for tags (see
    /// [`detect_in_survey`]), and the time it took (seconds, all threads).
    pub frames_considered: usize,
    pub frames_searched: usize,
    pub detect_s: f64,
    /// Every sighting of a surveyed marker: frame, marker, corners in raw pixels (for
    /// drawing), the vehicle pose it implies.
    #[serde(skip)]
    pub sightings: Vec<SightingPose>,
}

impl MarkerSummary {
    /// Anchors from markers in the final solve (one per frame that saw a used marker).
    pub fn anchors_used(&self) -> usize {
        let used: BTreeSet<u32> = self
            .markers
            .iter()
            .filter(|m| m.status == MarkerStatus::Used)
            .map(|m| m.marker_id)
            .collect();
        self.sightings
            .iter()
            .filter(|s| used.contains(&s.marker_id))
            .map(|s| s.frame)
            .collect::<BTreeSet<_>>()
            .len()
    }
}

/// One sighting of a surveyed marker with the pose it implies.
#[derive(Clone, Debug, PartialEq)]
pub struct SightingPose {
    pub frame: usize,
    pub frame_id: String,
    pub marker_id: u32,
    pub corners_px: [[f64; 2]; 4],
    pub world_from_vehicle: Pose2,
    /// Position and heading sigma of the anchor it gives (metres, radians).
    pub sigma: [f64; 2],
}

/// How far a marker's sightings may be from the map the rest gives before it is left
/// out: 8 cm plus 2 % of the distance to the nearest other anchor (the drift odometry
/// alone could add over it), and 2° in heading. A marker moved by a decimetre or more is
/// caught; a survey blunder of a few centimetres is not (its residual shows it).
pub const MARKER_TOLERANCE_M: f64 = 0.08;
pub const MARKER_TOLERANCE_PER_M: f64 = 0.02;
pub const MARKER_TOLERANCE_DEG: f64 = 2.0;

/// How a sighting's position and heading sigmas grow with the tag's distance from
/// the camera's axis (per metre of it, on the ceiling).
pub const OFF_AXIS_SIGMA_PER_M: f64 = 0.012;
pub const OFF_AXIS_HEADING_SIGMA_PER_M: f64 = 0.006;

/// A sighting whose corners fit the surveyed square worse than this (RMS on the
/// ceiling, after the height correction) is left out: a tag partly hidden, bent, or
/// mis-located.
pub const MAX_FIT_RMS_M: f64 = 0.004;

/// Searches the reference frames of the survey (not skipped, not excluded) for tags, in
/// parallel and in two passes: first the frames [`first_pass`] picks (one every half
/// of the travel over which a tag stays whole in view), with the quick search of
/// [`DetectorSettings::enclosing_only`]; then, in full, every frame up to the
/// first-pass frames either side of one that saw a tag, and those two, and so on while
/// they see one. A tag seen whole over that much travel is found in every frame that
/// sees it; where frames see none, the search costs an eighth of searching each in full
/// (the simulator's camera at the default 0.5 m spacing). `progress(done, total)` counts frames, searched or passed over. Frames that
/// cannot be decoded are left to the mosaic build to report.
pub fn detect_in_survey(
    survey: &Survey,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> SurveySearch {
    if survey.markers.is_empty() {
        return SurveySearch::default();
    }
    let sizes = survey.markers.iter().fold((f64::MAX, 0.0f64), |(a, b), m| {
        (a.min(m.size_m), b.max(m.size_m))
    });
    let frames: Vec<usize> = (0..survey.frames.len())
        .filter(|&i| {
            let f = &survey.frames[i];
            f.role == Role::Reference
                && !survey.is_skipped(&f.frame_id)
                && !survey.is_excluded(&f.frame_id)
                && survey
                    .markers
                    .iter()
                    .any(|m| m.on_level(f.level.as_deref()))
        })
        .collect();
    let total = frames.len();
    let plan = first_pass(survey, &frames, sizes.1);
    let done = AtomicUsize::new(0);
    let search = |positions: &[usize], enclosing_only: bool| -> Vec<(usize, Vec<Detection>)> {
        positions
            .par_iter()
            .map(|&k| {
                if cancel.load(Ordering::Relaxed) {
                    return (k, Vec::new());
                }
                let frame = &survey.frames[frames[k]];
                let camera = survey.camera(frame);
                let settings = DetectorSettings::for_camera(camera, sizes);
                let found = match survey.frame_image(frame) {
                    // A frame that shows a tag to the quick search is searched whole:
                    // another tag there may have a broken ring.
                    Ok(image) if enclosing_only => {
                        let quick = DetectorSettings {
                            enclosing_only: true,
                            ..settings
                        };
                        if detect(&image, camera, &quick).is_empty() {
                            Vec::new()
                        } else {
                            detect(&image, camera, &settings)
                        }
                    }
                    Ok(image) => detect(&image, camera, &settings),
                    Err(_) => Vec::new(),
                };
                // A first-pass frame searched again in full was counted already.
                if enclosing_only || !plan.first[k] {
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                }
                (k, found)
            })
            .collect()
    };
    let first: Vec<usize> = (0..total).filter(|&k| plan.first[k]).collect();
    // The first pass only has to find each tag once: where it is seen whole nearer the
    // centre, its ring is whole too.
    let mut results: BTreeMap<usize, Vec<Detection>> = search(&first, true).into_iter().collect();
    // Frames searched in full: first-pass frames where the quick search found a tag were.
    let mut whole: Vec<bool> = (0..total)
        .map(|k| results.get(&k).is_some_and(|found| !found.is_empty()))
        .collect();
    let mut grow: Vec<usize> = (0..total).filter(|&k| whole[k]).collect();
    let mut searched = first.len();
    // Around each first-pass frame that saw a tag: every frame up to its first-pass
    // neighbours, and those neighbours in full (the quick search may have missed the tag
    // there, towards the image's edge); again around a neighbour that sees one.
    while !grow.is_empty() && !cancel.load(Ordering::Relaxed) {
        let mut wanted = vec![false; total];
        for &k in &grow {
            for (j, want) in wanted
                .iter_mut()
                .enumerate()
                .take(plan.after[k])
                .skip(plan.before[k])
            {
                *want |= plan.sequence_of[j] == plan.sequence_of[k] && !whole[j];
            }
            for j in plan.neighbours[k].into_iter().flatten() {
                wanted[j] |= !whole[j];
            }
        }
        let batch: Vec<usize> = (0..total).filter(|&j| wanted[j]).collect();
        searched += batch.iter().filter(|&&j| !plan.first[j]).count();
        for &j in &batch {
            whole[j] = true;
        }
        let found = search(&batch, false);
        grow = found
            .iter()
            .filter(|(j, found)| plan.first[*j] && !found.is_empty())
            .map(|(j, _)| *j)
            .collect();
        results.extend(found);
    }
    done.fetch_add(total - searched, Ordering::Relaxed);
    progress(done.load(Ordering::Relaxed).min(total), total);
    let frames = &frames;
    let mut sightings: Vec<Sighting> = results
        .into_iter()
        .flat_map(|(k, found)| {
            let frame = &survey.frames[frames[k]];
            found.into_iter().map(move |detection| Sighting {
                frame: frames[k],
                frame_id: frame.frame_id.clone(),
                detection,
            })
        })
        .collect();
    sightings.sort_by(|a, b| {
        a.frame
            .cmp(&b.frame)
            .then(a.detection.id.cmp(&b.detection.id))
    });
    SurveySearch {
        sightings,
        frames_considered: total,
        frames_searched: searched,
    }
}

/// The tags found in a survey's frames.
#[derive(Clone, Debug, Default)]
pub struct SurveySearch {
    /// In order of frame, then id.
    pub sightings: Vec<Sighting>,
    /// Reference frames on a level with surveyed markers.
    pub frames_considered: usize,
    /// Those of them searched (the others lay between first-pass frames that saw none).
    pub frames_searched: usize,
}

/// Which frames the first pass searches, and for each frame the span of frames
/// (`before[k]..after[k]`, positions in the list searched, those of its sequence only)
/// between the first-pass frames either side of it in its camera's sequence, and those
/// two frames.
struct SearchPlan {
    first: Vec<bool>,
    /// A sequence's first position stands for it.
    sequence_of: Vec<usize>,
    before: Vec<usize>,
    after: Vec<usize>,
    /// A first-pass frame's first-pass neighbours in its sequence.
    neighbours: Vec<[Option<usize>; 2]>,
}

/// Plans the first pass over `frames` (survey indices, in order): each camera's
/// sequence on each level by [`first_pass_of_sequence`].
fn first_pass(survey: &Survey, frames: &[usize], tag_size_m: f64) -> SearchPlan {
    let n = frames.len();
    let mut first = vec![false; n];
    let mut sequences: BTreeMap<(usize, Option<&str>), Vec<usize>> = BTreeMap::new();
    for (k, &i) in frames.iter().enumerate() {
        let f = &survey.frames[i];
        sequences
            .entry((f.camera, f.level.as_deref()))
            .or_default()
            .push(k);
    }
    let (mut before, mut after, mut sequence_of) = (vec![0; n], vec![0; n], vec![0; n]);
    let mut neighbours = vec![[None; 2]; n];
    for sequence in sequences.values() {
        let camera = survey.camera(&survey.frames[frames[sequence[0]]]);
        let odom_from_camera: Vec<Option<Pose2>> = sequence
            .iter()
            .map(|&k| {
                survey.frames[frames[k]]
                    .odom
                    .map(|odom| odom * camera.vehicle_from_camera)
            })
            .collect();
        let taken = first_pass_of_sequence(camera, tag_size_m, &odom_from_camera);
        for (&k, take) in sequence.iter().zip(taken) {
            first[k] = take;
        }
        // Each first-pass frame's span: up to the first-pass frames either side.
        let firsts: Vec<usize> = sequence.iter().copied().filter(|&k| first[k]).collect();
        for (f, &k) in firsts.iter().enumerate() {
            before[k] = match f.checked_sub(1) {
                Some(p) => firsts[p] + 1,
                None => sequence[0],
            };
            after[k] = firsts
                .get(f + 1)
                .copied()
                .unwrap_or(sequence[sequence.len() - 1] + 1);
            neighbours[k] = [
                f.checked_sub(1).map(|p| firsts[p]),
                firsts.get(f + 1).copied(),
            ];
        }
        for &k in sequence {
            sequence_of[k] = sequence[0];
        }
    }
    SearchPlan {
        first,
        sequence_of,
        before,
        after,
        neighbours,
    }
}

/// How far (metres, by the odometry, in the camera's forward and left axes) the camera
/// of `camera` may move between two first-pass frames for tags of edge up to
/// `tag_size_m`: the half-sides of the largest centred rectangle that the lens images
/// whole on the ceiling, less a tag size each. A tag crossing that rectangle stays
/// whole in view over twice this, so two first-pass frames see it while the odometry
/// is right, and one even where it reports only 60 % of the motion (a slipping wheel).
pub fn first_pass_box_m(camera: &Camera, tag_size_m: f64) -> [f64; 2] {
    let k = &camera.intrinsics;
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let n = 64;
    let border: Vec<[f64; 2]> = (0..=n)
        .flat_map(|i| {
            let t = f64::from(i) / f64::from(n);
            [
                [t * w - 0.5, -0.5],
                [t * w - 0.5, h - 0.5],
                [-0.5, t * h - 0.5],
                [w - 0.5, t * h - 0.5],
            ]
        })
        .filter_map(|pixel| camera.pixel_to_ceiling_in_camera(pixel))
        .collect();
    // The footprint's half-extents on either side of the optical axis bound the
    // rectangle; of the rectangles that leave every border point outside, the one of
    // largest area: for each border point's distance from the forward axis as the
    // half-height, the half-width the points nearer that axis leave.
    let limit = camera.ceiling_distance_m * k.max_radius().min(50.0);
    let half = |axis: usize| {
        let (lo, hi) = border.iter().fold((0.0f64, 0.0f64), |(lo, hi), p| {
            (lo.min(p[axis]), hi.max(p[axis]))
        });
        (-lo).min(hi).min(limit)
    };
    let (x0, y0) = (half(0), half(1));
    if !(x0 > 0.0 && y0 > 0.0) {
        return [0.0, 0.0];
    }
    let [x, y] = border
        .iter()
        .map(|p| p[1].abs().min(y0))
        .chain([y0])
        .map(|y| {
            let x = border
                .iter()
                .filter(|p| p[1].abs() < y)
                .fold(x0, |x, p| x.min(p[0].abs()));
            [x, y]
        })
        .fold([0.0, 0.0], |best, r| {
            if r[0] * r[1] > best[0] * best[1] {
                r
            } else {
                best
            }
        });
    [(x - tag_size_m).max(0.0), (y - tag_size_m).max(0.0)]
}

/// Which frames of one camera's sequence (their odometry poses of the camera, in order;
/// `None` without odometry) the first pass searches: the first and the last, every
/// frame without odometry, and enough others that the camera never moves further than
/// [`first_pass_box_m`] along either of its axes, or turns more than 15°, between two
/// of them.
pub fn first_pass_of_sequence(
    camera: &Camera,
    tag_size_m: f64,
    odom_from_camera: &[Option<Pose2>],
) -> Vec<bool> {
    let [reach_x, reach_y] = first_pass_box_m(camera, tag_size_m);
    let mut taken = vec![false; odom_from_camera.len()];
    let mut last: Option<Pose2> = None;
    for (k, &pose) in odom_from_camera.iter().enumerate() {
        let next = odom_from_camera.get(k + 1).copied().flatten();
        let take = match (last, pose, next) {
            (Some(last), Some(_), Some(next)) => {
                let last_from_next = last.inverse() * next;
                last_from_next.x.abs() > reach_x
                    || last_from_next.y.abs() > reach_y
                    || wrap_angle(last_from_next.theta).abs() > 15f64.to_radians()
            }
            _ => true,
        };
        if take {
            taken[k] = true;
            last = pose;
        }
    }
    taken
}

/// The rigid transform `b_from_a` that best puts points `a` on points `b` (2-D
/// Procrustes), and the RMS distance left.
pub fn procrustes(a: &[[f64; 2]], b: &[[f64; 2]]) -> (Pose2, f64) {
    let n = a.len().min(b.len()).max(1) as f64;
    let mean = |p: &[[f64; 2]]| {
        p.iter()
            .fold([0.0, 0.0], |s, q| [s[0] + q[0] / n, s[1] + q[1] / n])
    };
    let (ca, cb) = (mean(a), mean(b));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (p, q) in a.iter().zip(b) {
        let (u, v) = ([p[0] - ca[0], p[1] - ca[1]], [q[0] - cb[0], q[1] - cb[1]]);
        sxx += u[0] * v[0] + u[1] * v[1];
        sxy += u[0] * v[1] - u[1] * v[0];
    }
    let theta = sxy.atan2(sxx);
    let rotated = Pose2::new(0.0, 0.0, theta).transform(ca);
    let t = Pose2::new(cb[0] - rotated[0], cb[1] - rotated[1], theta);
    let rms = (a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            let r = t.transform(*p);
            (r[0] - q[0]).powi(2) + (r[1] - q[1]).powi(2)
        })
        .sum::<f64>()
        / n)
        .sqrt();
    (t, rms)
}

/// The size of a detected square relative to the surveyed one: above 1 when the tag is
/// nearer the camera than the nominal ceiling plane.
fn apparent_scale(detection: &Detection, size_m: f64) -> f64 {
    let c = &detection.corners_in_camera;
    let centre = [
        (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
        (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
    ];
    let spread = (c
        .iter()
        .map(|p| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2))
        .sum::<f64>()
        / 4.0)
        .sqrt();
    spread / (size_m / std::f64::consts::SQRT_2)
}

/// The vehicle pose a sighting implies, with its corners taken to the tag's height
/// (`scale`: the marker's apparent scale), and the RMS corner misfit on the ceiling.
pub fn vehicle_pose(
    camera: &Camera,
    marker: &Marker,
    detection: &Detection,
    scale: f64,
) -> (Pose2, f64) {
    let in_vehicle: Vec<[f64; 2]> = detection
        .corners_in_camera
        .iter()
        .map(|p| {
            camera
                .vehicle_from_camera
                .transform([p[0] / scale, p[1] / scale])
        })
        .collect();
    let in_world = marker.corners_in_world();
    procrustes(&in_vehicle, &in_world)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Sightings by marker, each marker's apparent scale, and the problems.
pub type SightingPoses = (
    BTreeMap<u32, Vec<SightingPose>>,
    BTreeMap<u32, f64>,
    Vec<SightingProblem>,
);

/// Sightings grouped by surveyed marker, each with its pose, and the problems: ids not
/// in `markers.csv` (or on another level), and sightings that fit poorly.
pub fn sighting_poses(survey: &Survey, sightings: &[Sighting]) -> SightingPoses {
    let mut problems = Vec::new();
    let mut by_marker: BTreeMap<u32, Vec<&Sighting>> = BTreeMap::new();
    for s in sightings {
        let level = survey.frames[s.frame].level.as_deref();
        match survey
            .markers
            .iter()
            .find(|m| m.marker_id == s.detection.id)
        {
            Some(m) if m.on_level(level) => by_marker.entry(m.marker_id).or_default().push(s),
            Some(m) => problems.push(SightingProblem {
                marker_id: s.detection.id,
                frame_id: s.frame_id.clone(),
                reason: format!(
                    "seen on level `{}` but surveyed on level `{}`",
                    level.unwrap_or("-"),
                    m.level.as_deref().unwrap_or("-")
                ),
            }),
            None => problems.push(SightingProblem {
                marker_id: s.detection.id,
                frame_id: s.frame_id.clone(),
                reason: "seen but not in markers.csv".into(),
            }),
        }
    }
    let mut poses: BTreeMap<u32, Vec<SightingPose>> = BTreeMap::new();
    let mut scales: BTreeMap<u32, f64> = BTreeMap::new();
    for (id, list) in by_marker {
        let Some(marker) = survey.markers.iter().find(|m| m.marker_id == id) else {
            continue;
        };
        // The tag's height is one number for all its sightings: the median of their
        // apparent scales (one frame's is noisy; the tag's relief is not).
        let Some(scale) = median(
            list.iter()
                .map(|s| apparent_scale(&s.detection, marker.size_m))
                .collect(),
        ) else {
            continue;
        };
        scales.insert(id, scale);
        for s in list {
            let camera = survey.camera(&survey.frames[s.frame]);
            let (pose, rms) = vehicle_pose(camera, marker, &s.detection, scale);
            if rms.is_nan() || rms > MAX_FIT_RMS_M {
                problems.push(SightingProblem {
                    marker_id: id,
                    frame_id: s.frame_id.clone(),
                    reason: format!(
                        "corners fit the surveyed square to {:.1} mm RMS (limit {:.1} mm): left out",
                        rms * 1e3,
                        MAX_FIT_RMS_M * 1e3
                    ),
                });
                continue;
            }
            // Off the optical axis a tag on rough rock is seen obliquely: its tilt shears
            // it, and the pose it gives errs by about a centimetre per metre of offset
            // (measured on the simulator's relief). Sightings near the axis count most.
            let c = &s.detection.corners_in_camera;
            let reach = (c[0][0] + c[2][0]).hypot(c[0][1] + c[2][1]) / 2.0;
            let sigma_m = 0.001 + rms + s.detection.edge_rms_m + OFF_AXIS_SIGMA_PER_M * reach;
            let sigma_rad = 0.002 + OFF_AXIS_HEADING_SIGMA_PER_M * reach;
            poses.entry(id).or_default().push(SightingPose {
                frame: s.frame,
                frame_id: s.frame_id.clone(),
                marker_id: id,
                corners_px: s.detection.corners_px,
                world_from_vehicle: pose,
                sigma: [sigma_m, sigma_rad],
            });
        }
    }
    (poses, scales, problems)
}

/// Anchors from the sightings of `markers` (one per frame: a frame that sees several
/// tags gets their weighted mean), leaving out frames with an anchor in `manual`.
pub fn anchors_of(
    poses: &BTreeMap<u32, Vec<SightingPose>>,
    markers: &BTreeSet<u32>,
    manual: &[Anchor],
) -> Vec<Anchor> {
    let mut by_frame: BTreeMap<usize, Vec<&SightingPose>> = BTreeMap::new();
    for (id, list) in poses {
        if markers.contains(id) {
            for s in list {
                by_frame.entry(s.frame).or_default().push(s);
            }
        }
    }
    by_frame
        .into_values()
        .filter(|list| !manual.iter().any(|a| a.frame_id == list[0].frame_id))
        .map(|list| {
            let weights: Vec<f64> = list
                .iter()
                .map(|s| 1.0 / (s.sigma[0] * s.sigma[0]))
                .collect();
            let total: f64 = weights.iter().sum();
            let first = list[0].world_from_vehicle;
            let (mut x, mut y, mut dtheta) = (0.0, 0.0, 0.0);
            for (s, w) in list.iter().zip(&weights) {
                x += w * s.world_from_vehicle.x / total;
                y += w * s.world_from_vehicle.y / total;
                dtheta += w * wrap_angle(s.world_from_vehicle.theta - first.theta) / total;
            }
            let sigma = list
                .iter()
                .map(|s| s.sigma)
                .fold([f64::MAX; 2], |a, b| [a[0].min(b[0]), a[1].min(b[1])]);
            Anchor {
                frame_id: list[0].frame_id.clone(),
                pose: AnchorPose {
                    x,
                    y,
                    theta: Some(wrap_angle(first.theta + dtheta)),
                },
                sigma: Some(sigma),
            }
        })
        .collect()
}

/// How far a marker's sightings are from `poses`: the medians of position and heading
/// differences, each sighting weighted as its anchor is (those near the camera's axis
/// count most).
pub fn residual_of(sightings: &[SightingPose], poses: &[Option<Pose2>]) -> Option<(f64, f64)> {
    let mut d = Vec::new();
    let mut h = Vec::new();
    for s in sightings {
        if let Some(Some(p)) = poses.get(s.frame) {
            let w = 1.0 / (s.sigma[0] * s.sigma[0]);
            d.push((
                (p.x - s.world_from_vehicle.x).hypot(p.y - s.world_from_vehicle.y),
                w,
            ));
            h.push((wrap_angle(p.theta - s.world_from_vehicle.theta).abs(), w));
        }
    }
    Some((weighted_median(d)?, weighted_median(h)?.to_degrees()))
}

fn weighted_median(mut v: Vec<(f64, f64)>) -> Option<f64> {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = v.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for (value, w) in &v {
        acc += w;
        if acc >= total / 2.0 {
            return Some(*value);
        }
    }
    v.last().map(|x| x.0)
}

/// The distance from marker `id` to the nearest of the other markers and the manual
/// anchors, metres (`None`: nothing else anchors the map).
fn distance_to_other_anchors(
    survey: &Survey,
    id: u32,
    others: &BTreeSet<u32>,
    manual: &[Anchor],
) -> Option<f64> {
    let at = |m: &Marker| [m.world_from_marker.x, m.world_from_marker.y];
    let mine = at(survey.markers.iter().find(|m| m.marker_id == id)?);
    survey
        .markers
        .iter()
        .filter(|m| others.contains(&m.marker_id))
        .map(at)
        .chain(manual.iter().map(|a| [a.pose.x, a.pose.y]))
        .map(|p| (p[0] - mine[0]).hypot(p[1] - mine[1]))
        .min_by(f64::total_cmp)
}

/// Markers that disagree with the map the others give. For each marker the poses are
/// solved with every other anchor (`solve`) and its sightings compared with them; the
/// one furthest beyond the tolerance is left out and the rest checked again (a moved
/// marker bends the map near it, and could make its neighbours look wrong before it
/// is gone). With a single anchor source there is nothing to check against.
pub fn check_consistency(
    survey: &Survey,
    poses: &BTreeMap<u32, Vec<SightingPose>>,
    candidates: &BTreeSet<u32>,
    manual: &[Anchor],
    solve: &(dyn Fn(&[Anchor]) -> Vec<Option<Pose2>> + Sync),
    cancel: &AtomicBool,
) -> BTreeMap<u32, (f64, f64)> {
    let mut inconsistent = BTreeMap::new();
    let mut remaining = candidates.clone();
    while remaining.len() + usize::from(!manual.is_empty()) >= 2 && !cancel.load(Ordering::Relaxed)
    {
        let checks: Vec<(u32, f64, (f64, f64))> = remaining
            .par_iter()
            .filter_map(|&id| {
                let others: BTreeSet<u32> =
                    remaining.iter().copied().filter(|&o| o != id).collect();
                let mut anchors = manual.to_vec();
                anchors.extend(anchors_of(poses, &others, manual));
                let solved = solve(&anchors);
                let (offset, heading) = residual_of(poses.get(&id)?, &solved)?;
                let distance =
                    distance_to_other_anchors(survey, id, &others, manual).unwrap_or(0.0);
                let tolerance = MARKER_TOLERANCE_M + MARKER_TOLERANCE_PER_M * distance;
                let excess = (offset / tolerance).max(heading / MARKER_TOLERANCE_DEG);
                Some((id, excess, (offset, heading)))
            })
            .collect();
        let Some(&(worst, excess, found)) = checks.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
            break;
        };
        if excess <= 1.0 {
            break;
        }
        inconsistent.insert(worst, found);
        remaining.remove(&worst);
    }
    // A marker that shares frames with a moved one can look as wrong as it while the
    // moved one is in: each marker left out is checked again against the markers kept,
    // and comes back if it fits them.
    let left_out: Vec<u32> = inconsistent.keys().copied().collect();
    for id in left_out {
        let mut anchors = manual.to_vec();
        anchors.extend(anchors_of(poses, &remaining, manual));
        let solved = solve(&anchors);
        let Some((offset, heading)) = poses.get(&id).and_then(|s| residual_of(s, &solved)) else {
            continue;
        };
        let distance = distance_to_other_anchors(survey, id, &remaining, manual).unwrap_or(0.0);
        let tolerance = MARKER_TOLERANCE_M + MARKER_TOLERANCE_PER_M * distance;
        if offset <= tolerance && heading <= MARKER_TOLERANCE_DEG {
            inconsistent.remove(&id);
            remaining.insert(id);
        } else {
            inconsistent.insert(id, (offset, heading));
        }
    }
    inconsistent
}

#[cfg(test)]
mod tests;
