//! Plausibility of the pose solve's inputs: odometry that jumps away and back (a bad
//! reading, skipped), odometry that jumps and stays (reported), and anchors that
//! disagree with odometry and their neighbouring anchors (left out).

use super::State;
use crate::geometry::{Pose2, angle_diff};

/// The smallest jump between consecutive states that counts as implausible, metres.
pub const ODOMETRY_JUMP_MIN_M: f64 = 2.0;
/// A jump is implausible when it is also this many times the run's median step.
pub const ODOMETRY_JUMP_MEDIAN_FACTOR: f64 = 20.0;
/// The fastest a survey vehicle drives between two frames (54 km/h): a gap in the
/// frames (the camera paused while the vehicle drove on) allows this much more.
pub const VEHICLE_MAX_SPEED_M_S: f64 = 15.0;
/// The longest run of states that can be an odometry spike.
const SPIKE_MAX_STATES: usize = 3;

/// A run of consecutive states whose odometry leaves its neighbours and comes back.
pub(super) struct Spike {
    pub(super) states: std::ops::Range<usize>,
    pub(super) jump_m: f64,
    pub(super) limit_m: f64,
}

/// How far odometry may plausibly move between states `a` and `b`:
/// `max(2 m, 20 × the median step) + 15 m/s × the time between them`.
struct JumpLimit<'a> {
    pub(super) states: &'a [State],
    base_m: f64,
}

impl<'a> JumpLimit<'a> {
    fn new(states: &'a [State]) -> Self {
        let mut steps: Vec<f64> = states
            .windows(2)
            .map(|w| w[0].odom.distance(&w[1].odom))
            .collect();
        let base_m = if steps.is_empty() {
            ODOMETRY_JUMP_MIN_M
        } else {
            let mid = steps.len() / 2;
            let (_, median, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
            ODOMETRY_JUMP_MIN_M.max(ODOMETRY_JUMP_MEDIAN_FACTOR * *median)
        };
        Self { states, base_m }
    }

    fn step(&self, a: usize, b: usize) -> f64 {
        self.states[a].odom.distance(&self.states[b].odom)
    }

    fn limit(&self, a: usize, b: usize) -> f64 {
        let dt = (self.states[b].time_s - self.states[a].time_s).abs();
        self.base_m + VEHICLE_MAX_SPEED_M_S * dt
    }

    fn implausible(&self, a: usize, b: usize) -> bool {
        self.step(a, b) > self.limit(a, b)
    }
}

/// Runs of at most three states entered and left by implausible jumps, while the
/// states on either side of the run are plausibly close: one bad odometry reading (or
/// a few), not a path.
pub(super) fn odometry_spikes(states: &[State]) -> Vec<Spike> {
    let j = JumpLimit::new(states);
    let spike = |run: std::ops::Range<usize>| {
        // The jump into the run from the state before it (after it, for the first).
        let (a, b) = match run.start {
            0 => (run.end, 0),
            s => (s - 1, s),
        };
        Spike {
            jump_m: j.step(a, b),
            limit_m: j.limit(a, b),
            states: run,
        }
    };
    let mut out = Vec::new();
    let mut s = 1;
    // A first state far from the second, which is near the third.
    if states.len() >= 3 && j.implausible(0, 1) && !j.implausible(1, 2) {
        out.push(spike(0..1));
        s = 2;
    }
    while s < states.len() {
        if !j.implausible(s - 1, s) {
            s += 1;
            continue;
        }
        let found = (s + 1..=(s + SPIKE_MAX_STATES).min(states.len())).find(|&end| {
            // The run is s..end; the state after it (if any) is back near s - 1.
            if end == states.len() {
                end - s == 1
            } else {
                j.implausible(end - 1, end) && !j.implausible(s - 1, end)
            }
        });
        match found {
            Some(end) => {
                out.push(spike(s..end));
                s = end + 1;
            }
            None => s += 1,
        }
    }
    out
}

/// Consecutive states (after spikes are removed) still implausibly far apart.
pub(super) fn odometry_jumps(states: &[State]) -> Vec<(usize, usize, f64)> {
    let j = JumpLimit::new(states);
    (1..states.len())
        .filter(|&s| j.implausible(s - 1, s))
        .map(|s| (s - 1, s, j.step(s - 1, s)))
        .collect()
}

/// An anchor left out because it disagrees with its neighbours.
pub(super) struct AnchorOutlier {
    /// Index into the priors.
    pub(super) prior: usize,
    pub(super) checked: usize,
    pub(super) disagreeing: usize,
    /// The worst disagreeing pair's distances, in the world and by odometry.
    pub(super) world_m: f64,
    pub(super) odom_m: f64,
}

pub(super) struct AnchorVerdict {
    pub(super) outliers: Vec<AnchorOutlier>,
    /// Pairs that disagree where no third anchor can say which one is wrong.
    pub(super) unresolved: Vec<(usize, usize, f64, f64)>,
}

/// How far two anchors' distance may differ from odometry's: 1 m, plus 10 % of the
/// odometry path between them (percent-level scale error, slip, heading drift).
pub const ANCHOR_TOLERANCE_M: f64 = 1.0;
pub const ANCHOR_TOLERANCE_PER_M: f64 = 0.1;
/// How far two anchors' heading change may differ from odometry's: 0.2 rad plus
/// 0.01 rad per metre of path.
const ANCHOR_HEADING_TOLERANCE: (f64, f64) = (0.2, 0.01);
/// How many anchors on each side (in time) each anchor is checked against.
const ANCHOR_NEIGHBOURS: usize = 2;

/// Anchors that disagree with odometry and most of their neighbouring anchors. Each
/// anchor is compared with up to two anchors before and two after it: their distance
/// (and heading change, where both have one) against odometry's, within the
/// tolerance. The anchor that disagrees with the largest share of its neighbours (more
/// than half, at least two) is left out, and the rest compared again, until none does.
pub(super) fn anchor_outliers(
    odom: &[Pose2],
    priors: &[(usize, [f64; 2], Option<f64>)],
) -> AnchorVerdict {
    let mut path = vec![0.0; odom.len()];
    for s in 1..odom.len() {
        path[s] = path[s - 1] + odom[s - 1].distance(&odom[s]);
    }
    let mut order: Vec<usize> = (0..priors.len()).collect();
    order.sort_by_key(|&k| priors[k].0);
    // (world distance, odometry distance) of a disagreeing pair, None if they agree.
    let disagree = |a: usize, b: usize| -> Option<(f64, f64)> {
        let ((sa, pa, ta), (sb, pb, tb)) = (priors[a], priors[b]);
        let world = (pb[0] - pa[0]).hypot(pb[1] - pa[1]);
        let by_odometry = odom[sa].distance(&odom[sb]);
        let travelled = (path[sb] - path[sa]).abs();
        let heading_off = match (ta, tb) {
            (Some(ta), Some(tb)) => {
                let turned = odom[sb].theta - odom[sa].theta;
                angle_diff(tb - ta, turned).abs()
                    > ANCHOR_HEADING_TOLERANCE.0 + ANCHOR_HEADING_TOLERANCE.1 * travelled
            }
            _ => false,
        };
        ((world - by_odometry).abs() > ANCHOR_TOLERANCE_M + ANCHOR_TOLERANCE_PER_M * travelled
            || heading_off)
            .then_some((world, by_odometry))
    };
    let mut outliers = Vec::new();
    loop {
        let mut worst: Option<(f64, AnchorOutlier)> = None;
        for (pos, &k) in order.iter().enumerate() {
            let lo = pos.saturating_sub(ANCHOR_NEIGHBOURS);
            let hi = (pos + ANCHOR_NEIGHBOURS + 1).min(order.len());
            let neighbours = order[lo..hi].iter().filter(|&&j| j != k);
            let (mut checked, mut disagreeing, mut pair) = (0usize, 0usize, (0.0f64, 0.0f64));
            for &j in neighbours {
                checked += 1;
                if let Some((w, o)) = disagree(k, j) {
                    disagreeing += 1;
                    if (w - o).abs() >= (pair.0 - pair.1).abs() {
                        pair = (w, o);
                    }
                }
            }
            if checked < 2 || 2 * disagreeing <= checked {
                continue;
            }
            let share = disagreeing as f64 / checked as f64 + 1e-9 * (pair.0 - pair.1).abs();
            if worst.as_ref().is_none_or(|(w, _)| share > *w) {
                worst = Some((
                    share,
                    AnchorOutlier {
                        prior: k,
                        checked,
                        disagreeing,
                        world_m: pair.0,
                        odom_m: pair.1,
                    },
                ));
            }
        }
        let Some((_, outlier)) = worst else { break };
        order.retain(|&k| k != outlier.prior);
        outliers.push(outlier);
    }
    let unresolved = if order.len() == 2 {
        disagree(order[0], order[1])
            .map(|(w, o)| (order[0], order[1], w, o))
            .into_iter()
            .collect()
    } else {
        Vec::new()
    };
    AnchorVerdict {
        outliers,
        unresolved,
    }
}
