//! The simulated mine: galleries on two levels with a junction and a ramp, and the
//! vehicle paths of the mapping run and of the later query run.

use crate::geometry::{Pose2, wrap_angle};

pub const LEVEL_UPPER: &str = "L1";
pub const LEVEL_LOWER: &str = "L2";
/// Floor height of the lower level (the upper level's floor is at 0).
pub const LOWER_FLOOR_Z: f64 = -20.0;
/// Height of the ceiling above the floor.
pub const CEILING_ABOVE_FLOOR: f64 = 5.3;
/// Height of the Wi-Fi receiver and of pose-graph nodes above the floor.
pub const RECEIVER_ABOVE_FLOOR: f64 = 1.5;

/// A straight gallery: centreline from `a` to `b`.
#[derive(Clone, Debug)]
pub struct GallerySpec {
    pub name: &'static str,
    /// `None` for the ramp, which joins the levels and carries no mapped frames.
    pub level: Option<&'static str>,
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub floor_z: f64,
    pub width_m: f64,
}

impl GallerySpec {
    pub fn length(&self) -> f64 {
        (self.b[0] - self.a[0]).hypot(self.b[1] - self.a[1])
    }
    pub fn direction(&self) -> [f64; 2] {
        let l = self.length().max(1e-9);
        [(self.b[0] - self.a[0]) / l, (self.b[1] - self.a[1]) / l]
    }
    /// `(along, lateral)` of a point: distance along the centreline from `a`, and signed
    /// distance to its left.
    pub fn local(&self, p: [f64; 2]) -> (f64, f64) {
        let d = self.direction();
        let (dx, dy) = (p[0] - self.a[0], p[1] - self.a[1]);
        (dx * d[0] + dy * d[1], -dx * d[1] + dy * d[0])
    }
}

/// One piece of a vehicle path.
#[derive(Clone, Debug)]
pub struct Leg {
    pub points: Vec<[f64; 2]>,
    /// Whether frames are captured on this leg.
    pub capture: bool,
    pub gallery: &'static str,
    pub level: Option<&'static str>,
    /// Floor height at the leg's start and end (interpolated along it).
    pub floor_z: (f64, f64),
}

pub(super) fn line(a: [f64; 2], b: [f64; 2]) -> Vec<[f64; 2]> {
    let n = ((a[0] - b[0]).hypot(a[1] - b[1]) / 0.02).ceil().max(1.0) as usize;
    (0..=n).map(|i| lerp2(a, b, i as f64 / n as f64)).collect()
}

fn lerp2(a: [f64; 2], b: [f64; 2], t: f64) -> [f64; 2] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
}

/// Cubic Hermite curve between two poses, tangents scaled by the chord length.
fn hermite(p0: [f64; 2], h0: f64, p1: [f64; 2], h1: f64) -> Vec<[f64; 2]> {
    let chord = (p1[0] - p0[0]).hypot(p1[1] - p0[1]).max(1.0);
    let k = chord * 1.2;
    let m0 = [k * h0.cos(), k * h0.sin()];
    let m1 = [k * h1.cos(), k * h1.sin()];
    let n = (chord * 60.0).ceil() as usize + 50;
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let (t2, t3) = (t * t, t * t * t);
            let (a, b, c, d) = (
                2.0 * t3 - 3.0 * t2 + 1.0,
                t3 - 2.0 * t2 + t,
                -2.0 * t3 + 3.0 * t2,
                t3 - t2,
            );
            [
                a * p0[0] + b * m0[0] + c * p1[0] + d * m1[0],
                a * p0[1] + b * m0[1] + c * p1[1] + d * m1[1],
            ]
        })
        .collect()
}

/// The mine for a main-drift length `length_m`.
#[derive(Clone, Debug)]
pub struct Mine {
    pub length_m: f64,
    pub galleries: Vec<GallerySpec>,
    /// Ramp centreline from the crosscut's end (upper level) to the lower drift's west end.
    pub ramp: Vec<[f64; 2]>,
}

impl Mine {
    pub fn new(length_m: f64) -> Mine {
        let l = length_m;
        let junction_x = 0.6 * l;
        let crosscut_end = [junction_x, 0.4 * l];
        let lower_west = [0.15 * l, 3.0];
        let galleries = vec![
            GallerySpec {
                name: "drift_1",
                level: Some(LEVEL_UPPER),
                a: [0.0, 0.0],
                b: [l, 0.0],
                floor_z: 0.0,
                width_m: 5.5,
            },
            GallerySpec {
                name: "crosscut_1",
                level: Some(LEVEL_UPPER),
                a: [junction_x, 0.0],
                b: crosscut_end,
                floor_z: 0.0,
                width_m: 5.0,
            },
            GallerySpec {
                name: "drift_2",
                level: Some(LEVEL_LOWER),
                a: lower_west,
                b: [0.95 * l, 3.0],
                floor_z: LOWER_FLOOR_Z,
                width_m: 5.5,
            },
        ];
        let ramp = hermite(crosscut_end, std::f64::consts::FRAC_PI_2, lower_west, 0.0);
        Mine {
            length_m,
            galleries,
            ramp,
        }
    }

    pub fn gallery(&self, name: &str) -> Option<&GallerySpec> {
        self.galleries.iter().find(|g| g.name == name)
    }

    /// The galleries of a level.
    pub fn level_galleries<'a>(
        &'a self,
        level: &'a str,
    ) -> impl Iterator<Item = &'a GallerySpec> + 'a {
        self.galleries
            .iter()
            .filter(move |g| g.level == Some(level))
    }

    /// The mapping run: the upper drift east, a turnaround bay and back, the crosscut
    /// north, down the ramp, the lower drift east.
    pub fn mapping_legs(&self) -> Vec<Leg> {
        let l = self.length_m;
        let jx = 0.6 * l;
        let up = Some(LEVEL_UPPER);
        let e = 0.0;
        let n = std::f64::consts::FRAC_PI_2;
        let w = std::f64::consts::PI;
        let lower_west = [0.15 * l, 3.0];
        let mut bay = hermite([l - 1.5, 0.0], e, [l + 3.0, 4.0], n);
        bay.extend(
            hermite([l + 3.0, 4.0], n, [l - 2.5, 0.8], w)
                .into_iter()
                .skip(1),
        );
        let mut back = line([l - 2.5, 0.8], [jx + 3.5, 0.8]);
        back.extend(
            hermite([jx + 3.5, 0.8], w, [jx, 3.5], n)
                .into_iter()
                .skip(1),
        );
        let mut ramp = line([jx, 0.4 * l - 1.5], [jx, 0.4 * l]);
        ramp.extend(self.ramp.iter().skip(1).copied());
        ramp.extend(
            line(lower_west, [lower_west[0] + 1.5, 3.0])
                .into_iter()
                .skip(1),
        );
        vec![
            Leg {
                points: line([1.5, 0.0], [l - 1.5, 0.0]),
                capture: true,
                gallery: "drift_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: bay,
                capture: false,
                gallery: "drift_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: back,
                capture: false,
                gallery: "drift_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: line([jx, 3.5], [jx, 0.4 * l - 1.5]),
                capture: true,
                gallery: "crosscut_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: ramp,
                capture: false,
                gallery: "ramp_1",
                level: None,
                floor_z: (0.0, LOWER_FLOOR_Z),
            },
            Leg {
                points: line([lower_west[0] + 1.5, 3.0], [0.95 * l - 1.5, 3.0]),
                capture: true,
                gallery: "drift_2",
                level: Some(LEVEL_LOWER),
                floor_z: (LOWER_FLOOR_Z, LOWER_FLOOR_Z),
            },
        ]
    }

    /// The query run, driven the other way: the lower drift west, up the ramp, the
    /// crosscut south, the upper drift west.
    pub fn query_legs(&self) -> Vec<Leg> {
        let l = self.length_m;
        let jx = 0.6 * l;
        let up = Some(LEVEL_UPPER);
        let lower_west = [0.15 * l, 3.0];
        let mut ramp = line([lower_west[0] + 1.5, 3.0], lower_west);
        ramp.extend(self.ramp.iter().rev().skip(1).copied());
        ramp.extend(line([jx, 0.4 * l], [jx, 0.4 * l - 1.5]).into_iter().skip(1));
        let s = -std::f64::consts::FRAC_PI_2;
        let w = std::f64::consts::PI;
        vec![
            Leg {
                points: line([0.95 * l - 2.0, 3.0], [lower_west[0] + 1.5, 3.0]),
                capture: true,
                gallery: "drift_2",
                level: Some(LEVEL_LOWER),
                floor_z: (LOWER_FLOOR_Z, LOWER_FLOOR_Z),
            },
            Leg {
                points: ramp,
                capture: false,
                gallery: "ramp_1",
                level: None,
                floor_z: (LOWER_FLOOR_Z, 0.0),
            },
            Leg {
                points: line([jx, 0.4 * l - 1.5], [jx, 3.5]),
                capture: true,
                gallery: "crosscut_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: hermite([jx, 3.5], s, [jx - 3.5, 0.0], w),
                capture: false,
                gallery: "drift_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
            Leg {
                points: line([jx - 3.5, 0.0], [1.5, 0.0]),
                capture: true,
                gallery: "drift_1",
                level: up,
                floor_z: (0.0, 0.0),
            },
        ]
    }
}

/// A point of a path resampled by arc length.
#[derive(Clone, Debug)]
pub struct PathSample {
    /// Arc length from the start of the run.
    pub s: f64,
    pub centre: [f64; 2],
    pub heading: f64,
    pub leg: usize,
    /// Floor height here.
    pub floor_z: f64,
}

/// Concatenates legs and resamples them every `ds` metres of arc length.
pub fn resample(legs: &[Leg], ds: f64) -> Vec<PathSample> {
    let mut pts: Vec<([f64; 2], usize, f64)> = Vec::new(); // point, leg, fraction along leg
    for (i, leg) in legs.iter().enumerate() {
        let n = leg.points.len().saturating_sub(1).max(1) as f64;
        for (k, p) in leg.points.iter().enumerate() {
            if let Some(last) = pts.last()
                && (last.0[0] - p[0]).hypot(last.0[1] - p[1]) < 1e-9
            {
                continue;
            }
            pts.push((*p, i, k as f64 / n));
        }
    }
    let mut out = Vec::new();
    let mut s_next = 0.0;
    let mut s_acc = 0.0;
    for w in pts.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        let seg = (b[0] - a[0]).hypot(b[1] - a[1]);
        let heading = (b[1] - a[1]).atan2(b[0] - a[0]);
        while s_next <= s_acc + seg {
            let t = ((s_next - s_acc) / seg).clamp(0.0, 1.0);
            let leg_index = if t < 0.5 { w[0].1 } else { w[1].1 };
            let leg = &legs[leg_index];
            let frac = if w[0].1 == w[1].1 {
                w[0].2 + (w[1].2 - w[0].2) * t
            } else if t < 0.5 {
                1.0
            } else {
                0.0
            };
            out.push(PathSample {
                s: s_next,
                centre: lerp2(a, b, t),
                heading,
                leg: leg_index,
                floor_z: leg.floor_z.0 + (leg.floor_z.1 - leg.floor_z.0) * frac,
            });
            s_next += ds;
        }
        s_acc += seg;
    }
    out
}

/// How the vehicle wanders about the centreline on a run.
#[derive(Clone, Copy, Debug)]
pub struct Wander {
    pub offset_m: f64,
    pub amplitude_m: f64,
    pub wavelength_m: f64,
    pub phase: f64,
    pub yaw_jitter_rad: f64,
    pub yaw_seed: u32,
}

/// The vehicle's true pose at each path sample: offset sideways from the centreline,
/// heading following the offset's slope plus a slow yaw wobble.
pub fn vehicle_poses(samples: &[PathSample], wander: &Wander) -> Vec<Pose2> {
    let k = 2.0 * std::f64::consts::PI / wander.wavelength_m;
    samples
        .iter()
        .enumerate()
        .map(|(i, p)| {
            // Smooth the centreline heading over neighbours (its polyline is piecewise).
            let lo = i.saturating_sub(4);
            let hi = (i + 4).min(samples.len() - 1);
            let (mut sx, mut sy) = (0.0, 0.0);
            for q in &samples[lo..=hi] {
                sx += q.heading.cos();
                sy += q.heading.sin();
            }
            let heading = sy.atan2(sx);
            let offset = wander.offset_m + wander.amplitude_m * (k * p.s + wander.phase).sin();
            let slope = wander.amplitude_m * k * (k * p.s + wander.phase).cos();
            let left = [-heading.sin(), heading.cos()];
            let yaw = wander.yaw_jitter_rad * super::noise::perlin(wander.yaw_seed, p.s / 6.0, 0.5);
            Pose2::new(
                p.centre[0] + offset * left[0],
                p.centre[1] + offset * left[1],
                wrap_angle(heading + slope.atan() + yaw),
            )
        })
        .collect()
}
