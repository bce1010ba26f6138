//! Survey marks for the simulator: AprilTag 36h11 tags painted on the ceiling at
//! surveyed poses (black square, one cell of white quiet zone), box-filtered over each
//! pixel's footprint so their edges are as sharp as the lens allows, and the
//! `markers.csv` rows a surveyor would write (with the survey's own small errors).

use crate::geometry::Pose2;
use crate::markers::tag36h11;
use crate::rng::Rng;
use crate::survey::{Frame, Marker, MarkerFamily, Role};

/// Albedo of the printed black and white.
const INK: f64 = 0.05;
const PAPER: f64 = 0.85;

/// A tag as painted: where it truly is (the survey may be a little off).
#[derive(Clone, Debug, PartialEq)]
pub struct PaintedTag {
    pub id: u32,
    pub world_from_tag: Pose2,
    pub size_m: f64,
}

impl PaintedTag {
    /// The albedo at world `(x, y)` averaged over a `footprint`-metre box, with `rock`
    /// the ceiling's albedo there; `None` away from the tag and its quiet zone.
    pub fn albedo(&self, x: f64, y: f64, footprint: f64, rock: impl Fn() -> f64) -> Option<f64> {
        let cell = self.size_m / tag36h11::CELLS as f64;
        let reach = 5.0 * cell + footprint;
        if (x - self.world_from_tag.x).abs() > 1.5 * reach
            || (y - self.world_from_tag.y).abs() > 1.5 * reach
        {
            return None;
        }
        let [lx, ly] = self.world_from_tag.inverse().transform([x, y]);
        let (u, v) = (lx / cell + 4.0, ly / cell + 4.0);
        let b = (footprint / cell).max(1e-6);
        if u < -1.0 - b || v < -1.0 - b || u > 9.0 + b || v > 9.0 + b {
            return None;
        }
        let value = |c: i64, r: i64| -> Option<f64> {
            if !(-1..=8).contains(&c) || !(-1..=8).contains(&r) {
                return None;
            }
            if c == -1 || r == -1 || c == 8 || r == 8 {
                return Some(PAPER);
            }
            let white = tag36h11::cell_is_white(self.id, c as usize, r as usize)?;
            Some(if white { PAPER } else { INK })
        };
        let (u0, u1, v0, v1) = (u - b / 2.0, u + b / 2.0, v - b / 2.0, v + b / 2.0);
        let mut sum = 0.0;
        let mut rock_value: Option<f64> = None;
        for r in v0.floor() as i64..=v1.floor() as i64 {
            let wy = (v1.min(r as f64 + 1.0) - v0.max(r as f64)).max(0.0);
            for c in u0.floor() as i64..=u1.floor() as i64 {
                let wx = (u1.min(c as f64 + 1.0) - u0.max(c as f64)).max(0.0);
                let a = match value(c, r) {
                    Some(a) => a,
                    None => *rock_value.get_or_insert_with(&rock),
                };
                sum += wx * wy * a;
            }
        }
        Some(sum / (b * b))
    }
}

/// Tags along each mapped gallery, as a surveyor places marks: one near each end and
/// evenly between, at most `spacing_m` apart, above the central camera's reference
/// frames (`legs`: their indices per mapped gallery, in driving order), up to 0.3 m
/// to either side of the vehicle's path, at any heading, with distinct ids. Returns
/// what is painted (with its level) and what `markers.csv` says: positions surveyed to
/// 1 mm, headings to 0.1°.
pub fn place(
    frames: &[Frame],
    legs: &[Vec<usize>],
    spacing_m: f64,
    size_m: f64,
    rng: &mut Rng,
) -> (Vec<(String, PaintedTag)>, Vec<Marker>) {
    let mut painted = Vec::new();
    let mut surveyed = Vec::new();
    let mut ids: Vec<u32> = Vec::new();
    for leg in legs {
        let poses: Vec<(usize, Pose2)> = leg
            .iter()
            .filter(|&&i| frames[i].role == Role::Reference)
            .filter_map(|&i| Some((i, frames[i].gt?)))
            .collect();
        if poses.is_empty() {
            continue;
        }
        let mut along = vec![0.0];
        for w in poses.windows(2) {
            let d = (w[1].1.x - w[0].1.x).hypot(w[1].1.y - w[0].1.y);
            along.push(along[along.len() - 1] + d);
        }
        let length = along[along.len() - 1];
        let intervals = (length / spacing_m).ceil().max(1.0) as usize;
        let mut picked: Vec<usize> = Vec::new();
        for j in 0..=intervals {
            let target = length * j as f64 / intervals as f64;
            let k = (0..poses.len())
                .min_by(|&a, &b| {
                    (along[a] - target)
                        .abs()
                        .total_cmp(&(along[b] - target).abs())
                })
                .unwrap_or(0);
            if !picked.contains(&k) {
                picked.push(k);
            }
        }
        for k in picked {
            let (i, gt) = poses[k];
            let mut id = (rng.uniform() * tag36h11::CODES.len() as f64) as u32;
            while ids.contains(&id) {
                id = (id + 1) % tag36h11::CODES.len() as u32;
            }
            ids.push(id);
            let [dx, dy] = gt.rotate([rng.range(-0.2, 0.2), rng.range(-0.3, 0.3)]);
            let truth = Pose2::new(
                gt.x + dx,
                gt.y + dy,
                rng.range(-std::f64::consts::PI, std::f64::consts::PI),
            );
            let level = frames[i].level.clone();
            painted.push((
                level.clone().unwrap_or_default(),
                PaintedTag {
                    id,
                    world_from_tag: truth,
                    size_m,
                },
            ));
            surveyed.push(Marker {
                marker_id: id,
                family: MarkerFamily::Tag36h11,
                world_from_marker: Pose2::new(
                    round(truth.x + rng.gauss(0.001), 1e4),
                    round(truth.y + rng.gauss(0.001), 1e4),
                    round(truth.theta + rng.gauss(0.1f64.to_radians()), 1e5),
                ),
                size_m,
                level,
            });
        }
    }
    (painted, surveyed)
}

fn round(v: f64, per_unit: f64) -> f64 {
    (v * per_unit).round() / per_unit
}
