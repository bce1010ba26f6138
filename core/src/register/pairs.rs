//! Which frames are registered to which: each reference frame with the next frames
//! of its camera, and with frames of other passes whose guessed footprints are close.

use super::Pair;
use crate::geometry::Pose2;
use crate::params::RegisterParams;
use crate::survey::{Role, Survey};
use std::collections::HashMap;

/// The pairs to register: each reference frame with the next `neighbours` frames of its
/// camera on its level, and with up to `loop_pairs` frames of other passes whose
/// guessed footprint centres are close (within 40 % of the footprint's short side),
/// never two frames of one instant.
pub fn candidate_pairs(
    survey: &Survey,
    world_from_vehicle_guess: &[Option<Pose2>],
    params: &RegisterParams,
) -> Vec<Pair> {
    if params.neighbours == 0 {
        return Vec::new();
    }
    let frames = &survey.frames;
    let placed: Vec<usize> = (0..frames.len())
        .filter(|&i| {
            frames[i].role == Role::Reference
                && !survey.is_skipped(&frames[i].frame_id)
                && world_from_vehicle_guess.get(i).copied().flatten().is_some()
        })
        .collect();
    let pose = |i: usize| world_from_vehicle_guess[i].unwrap_or(Pose2::IDENTITY);
    let camera = |i: usize| &survey.manifest.cameras[frames[i].camera];
    let centre = |i: usize| {
        let c = pose(i) * camera(i).vehicle_from_camera;
        [c.x, c.y]
    };
    let short_side = |i: usize| {
        let cam = camera(i);
        let k = &cam.intrinsics;
        let h = cam.ceiling_distance_m;
        (h * k.width as f64 / k.fx).min(h * k.height as f64 / k.fy)
    };
    let near = |a: usize, b: usize, fraction: f64| {
        let (pa, pb) = (centre(a), centre(b));
        (pa[0] - pb[0]).hypot(pa[1] - pb[1]) < fraction * short_side(a).min(short_side(b))
    };
    // Per level and camera, in time order.
    let mut runs: HashMap<(Option<&str>, usize), Vec<usize>> = HashMap::new();
    for &i in &placed {
        runs.entry((frames[i].level.as_deref(), frames[i].camera))
            .or_default()
            .push(i);
    }
    let mut pairs = Vec::new();
    let mut consecutive: std::collections::HashSet<(usize, usize)> = Default::default();
    let mut keys: Vec<_> = runs.keys().copied().collect();
    keys.sort();
    for key in keys {
        let Some(run) = runs.get_mut(&key) else {
            continue;
        };
        run.sort_by(|&a, &b| frames[a].time_s.total_cmp(&frames[b].time_s));
        for (k, &a) in run.iter().enumerate() {
            for &b in run.iter().skip(k + 1).take(params.neighbours as usize) {
                if frames[a].time_s != frames[b].time_s && near(a, b, 0.6) {
                    pairs.push(Pair {
                        from: a,
                        to: b,
                        loop_closure: false,
                    });
                    consecutive.insert((a, b));
                }
            }
        }
    }
    if params.loop_pairs > 0 {
        // Frames of other passes: a grid of footprint centres, one cell a short side.
        let cell = placed
            .iter()
            .map(|&i| short_side(i))
            .fold(f64::INFINITY, f64::min)
            .max(0.05);
        let key = |p: [f64; 2]| ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
        let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for &i in &placed {
            grid.entry(key(centre(i))).or_default().push(i);
        }
        // Time order within a camera's run, to tell the next frames from other passes.
        let mut rank: HashMap<usize, usize> = HashMap::new();
        for run in runs.values() {
            for (k, &i) in run.iter().enumerate() {
                rank.insert(i, k);
            }
        }
        let gap = params.neighbours as usize + 3;
        for &a in &placed {
            let (cx, cy) = key(centre(a));
            let mut found: Vec<(f64, usize)> = Vec::new();
            for gx in cx - 1..=cx + 1 {
                for gy in cy - 1..=cy + 1 {
                    for &b in grid.get(&(gx, gy)).map(Vec::as_slice).unwrap_or(&[]) {
                        let other_pass = frames[a].camera != frames[b].camera
                            || rank
                                .get(&a)
                                .copied()
                                .unwrap_or(0)
                                .abs_diff(rank.get(&b).copied().unwrap_or(0))
                                > gap;
                        if frames[b].time_s > frames[a].time_s
                            && frames[a].level == frames[b].level
                            && other_pass
                            && !consecutive.contains(&(a, b))
                            && near(a, b, 0.4)
                        {
                            let (pa, pb) = (centre(a), centre(b));
                            found.push(((pa[0] - pb[0]).hypot(pa[1] - pb[1]), b));
                        }
                    }
                }
            }
            found.sort_by(|x, y| x.0.total_cmp(&y.0));
            pairs.extend(
                found
                    .into_iter()
                    .take(params.loop_pairs as usize)
                    .map(|(_, b)| Pair {
                        from: a,
                        to: b,
                        loop_closure: true,
                    }),
            );
        }
    }
    pairs
}
