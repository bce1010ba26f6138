//! The pairs' shift across their baseline, from the windows and from the plane's
//! registration together. The back displaces a pixel along the cameras' baseline only,
//! so the registration on the plane measures the shift across it as exactly as on a
//! flat back, while the windows' small patches measure it worse where the texture is
//! weak or repeats (the moon's craters, bricks). Each pair's edge on the back takes the
//! two measurements weighted by their sigmas, the windows' scaled so that the pairs'
//! disagreements have the spread their sigmas together say.

use super::windows::PairWindows;
use crate::geometry::Pose2;
use crate::register::Registration;
use std::collections::HashMap;

/// The median of a χ² variable of one degree of freedom: a normalised squared
/// disagreement's median where the sigmas are right.
const CHI2_1_MEDIAN: f64 = 0.454_936;

/// Two measurements further apart than this, in their sigmas together, are not both
/// right: see [`fused`].
const MAX_DISAGREEMENT: f64 = 4.0;

/// The scale of the windows' across sigmas is sought up to this.
const MAX_SCALE: f64 = 1e3;

/// A pair's two measurements of the shift across its baseline at its windows' centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Across {
    /// The plane's shift less the windows', metres, across the baseline in `from`'s
    /// axes (where the plane's registration puts the point of `to` that the windows put
    /// at the centre).
    pub(super) disagreement_m: f64,
    /// The unit vector across the baseline, `from`'s axes.
    pub(super) across: [f64; 2],
    pub(super) sigma_windows_m: f64,
    pub(super) sigma_plane_m: f64,
}

/// The two measurements of `edge` (the windows') and `plane` (the registration on the
/// plane of the same pair), `centre` the windows' mean position in the world and
/// `world_from_from` the pose the edge's `from` was corrected to.
pub(super) fn across_of(
    edge: &Registration,
    plane: &Registration,
    centre: [f64; 2],
    world_from_from: Pose2,
) -> Option<Across> {
    let t = edge.from_from_to;
    let len = t.x.hypot(t.y);
    if len.is_nan() || len <= 1e-6 {
        return None;
    }
    let across = [-t.y / len, t.x / len];
    let centre_in_from = world_from_from.inverse().transform(centre);
    let centre_in_to = t.inverse().transform(centre_in_from);
    let by_plane = plane.from_from_to.transform(centre_in_to);
    let d = [
        by_plane[0] - centre_in_from[0],
        by_plane[1] - centre_in_from[1],
    ];
    let a = Across {
        disagreement_m: d[0] * across[0] + d[1] * across[1],
        across,
        sigma_windows_m: edge.sigma_across_m,
        sigma_plane_m: plane.sigma_across_m,
    };
    (a.disagreement_m.is_finite() && a.sigma_windows_m > 0.0 && a.sigma_plane_m > 0.0).then_some(a)
}

/// The factor on the windows' across sigmas that makes the median of the pairs'
/// squared disagreements, each over its two variances, the χ² median (at least 1: the
/// windows are never trusted more than they say).
pub(super) fn windows_scale(pairs: &[Across]) -> f64 {
    let median_at = |k: f64| {
        let mut v: Vec<f64> = pairs
            .iter()
            .map(|a| {
                a.disagreement_m.powi(2)
                    / ((k * a.sigma_windows_m).powi(2) + a.sigma_plane_m.powi(2))
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    if pairs.is_empty() || median_at(1.0) <= CHI2_1_MEDIAN {
        return 1.0;
    }
    if median_at(MAX_SCALE) > CHI2_1_MEDIAN {
        return MAX_SCALE;
    }
    // The median falls as the scale grows: bisect on its logarithm.
    let (mut lo, mut hi) = (0.0f64, MAX_SCALE.ln());
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if median_at(mid.exp()) > CHI2_1_MEDIAN {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi.exp()
}

/// `edge` moved across its baseline to the sigma-weighted mean of its two
/// measurements (the windows' sigma times `scale`), its across sigma the mean's; where
/// the two disagree by more than [`MAX_DISAGREEMENT`] of their sigmas together, one of
/// them is wrong (a registration on the plane that a slipping wheel or a repeating
/// ceiling led astray) and the windows' edge stays as it was.
pub(super) fn fused(edge: &Registration, a: &Across, scale: f64) -> Registration {
    let vw = (scale * a.sigma_windows_m).powi(2);
    let vp = a.sigma_plane_m.powi(2);
    if a.disagreement_m.powi(2) > MAX_DISAGREEMENT.powi(2) * (vw + vp) {
        return *edge;
    }
    let shift = vw / (vw + vp) * a.disagreement_m;
    let mut out = *edge;
    out.from_from_to.x += shift * a.across[0];
    out.from_from_to.y += shift * a.across[1];
    out.sigma_across_m = (vw * vp / (vw + vp)).sqrt();
    out
}

/// Every edge of `edges` (the windows', read from `measured`) with its pair's
/// registration on the plane in `plane` (by pair index) fused across the baseline, the
/// windows' sigmas scaled by the level's pairs' disagreement (`level_of` each frame's
/// level); edges without one stay. `poses` are the corrected poses the edges were read
/// from.
pub(super) fn fuse(
    edges: &mut [Registration],
    plane: &[Registration],
    measured: &[PairWindows],
    poses: &[Option<Pose2>],
    level_of: &[usize],
) {
    // Each pair's registration on the plane and its windows' centre, by its frames.
    let by_pair: HashMap<(usize, usize), (&Registration, [f64; 2])> = measured
        .iter()
        .filter_map(|m| {
            let r = plane.get(m.pair_index)?;
            Some(((r.pair.from, r.pair.to), (r, m.centre)))
        })
        .collect();
    let both: Vec<Option<Across>> = edges
        .iter()
        .map(|e| {
            let &(on_plane, centre) = by_pair.get(&(e.pair.from, e.pair.to))?;
            let world_from_from = poses.get(e.pair.from).copied().flatten()?;
            across_of(e, on_plane, centre, world_from_from)
        })
        .collect();
    let levels = level_of.iter().copied().max().map_or(0, |m| m + 1);
    for level in 0..levels {
        let on_level = |e: &Registration| level_of.get(e.pair.from) == Some(&level);
        let mine: Vec<Across> = edges
            .iter()
            .zip(&both)
            .filter(|(e, _)| on_level(e))
            .filter_map(|(_, a)| *a)
            .collect();
        let scale = windows_scale(&mine);
        for (e, a) in edges.iter_mut().zip(&both) {
            if let (true, Some(a)) = (on_level(e), a) {
                *e = fused(e, a, scale);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::register::Pair;
    use crate::rng::Rng;

    fn registration(from_from_to: Pose2, along: f64, across: f64) -> Registration {
        Registration {
            pair: Pair {
                from: 0,
                to: 1,
                loop_closure: false,
            },
            from_from_to,
            sigma_m: along,
            sigma_across_m: across,
            sigma_rad: 1e-4,
            confidence: 1.0,
            score: 1.0,
            depth_step: None,
        }
    }

    #[test]
    fn the_disagreement_is_read_across_the_baseline_at_the_windows_centre() {
        // The windows say `to` is 0.5 m ahead; the plane says 2 mm to the left and
        // turned by 1 mrad about `to`'s origin, which moves the centre, 1 m ahead of
        // `to`, 1 mm further left.
        let edge = registration(Pose2::new(0.5, 0.0, 0.0), 2e-4, 2e-4);
        let plane = registration(Pose2::new(0.5, 0.002, 0.001), 3e-3, 3e-4);
        let world_from_from = Pose2::new(10.0, 5.0, std::f64::consts::FRAC_PI_2);
        let centre = world_from_from.transform([1.5, 0.0]);
        let a = across_of(&edge, &plane, centre, world_from_from).unwrap();
        assert!((a.across[0]).abs() < 1e-12 && (a.across[1] - 1.0).abs() < 1e-12);
        assert!((a.disagreement_m - 0.003).abs() < 1e-9, "{a:?}");
        // Along the baseline the two may disagree by centimetres (the back's parallax):
        // that is not read.
        let longer = registration(Pose2::new(0.52, 0.0, 0.0), 3e-3, 3e-4);
        let a = across_of(&edge, &longer, centre, world_from_from).unwrap();
        assert!(a.disagreement_m.abs() < 1e-12, "{a:?}");
    }

    #[test]
    fn the_windows_sigma_is_scaled_to_the_spread_of_the_disagreements_and_never_below_its_own() {
        // Windows off across by 1.3 mm (standard deviation) though they say 0.2 mm, the
        // plane off by 0.4 mm and saying so: the scale brings the windows' sigma near
        // 1.3 mm, and the fused shift is near the plane's.
        let mut rng = Rng::new(5);
        let (mut windows_err, mut fused_err) = (0.0, 0.0);
        let mut pairs = Vec::new();
        let mut truth = Vec::new();
        for _ in 0..400 {
            let (ew, ep) = (1.3e-3 * rng.normal(), 0.4e-3 * rng.normal());
            pairs.push(Across {
                disagreement_m: ep - ew,
                across: [0.0, 1.0],
                sigma_windows_m: 2e-4,
                sigma_plane_m: 4e-4,
            });
            truth.push(ew);
        }
        let scale = windows_scale(&pairs);
        assert!((scale * 2e-4 - 1.3e-3).abs() < 0.2e-3, "{scale}");
        let edge = registration(Pose2::new(0.5, 0.0, 0.0), 2e-4, 2e-4);
        for (a, ew) in pairs.iter().zip(&truth) {
            let mut e = edge;
            e.from_from_to.y = *ew;
            let f = fused(&e, a, scale);
            windows_err += ew * ew;
            fused_err += f.from_from_to.y.powi(2);
            assert!(f.sigma_across_m < 4e-4 && f.sigma_across_m > 3e-4, "{f:?}");
            assert_eq!(f.from_from_to.x, 0.5);
        }
        assert!(fused_err < 0.15 * windows_err, "{fused_err} {windows_err}");
        // Windows as good as they say (0.1 mm against the plane's 0.4): no scale, and
        // the fused shift stays near the windows'.
        let good: Vec<Across> = (0..400)
            .map(|_| Across {
                disagreement_m: 0.4e-3 * rng.normal() - 0.1e-3 * rng.normal(),
                across: [0.0, 1.0],
                sigma_windows_m: 2e-4,
                sigma_plane_m: 4e-4,
            })
            .collect();
        assert_eq!(windows_scale(&good), 1.0);
        assert_eq!(windows_scale(&[]), 1.0);
    }

    #[test]
    fn a_plane_registration_far_from_the_windows_leaves_the_edge_as_it_was() {
        // 5 mm apart where the two sigmas together are 0.45 mm: one is wrong, and the
        // windows, which see the back, are kept. At 1 mm the two are averaged.
        let edge = registration(Pose2::new(0.5, 0.0, 0.0), 2e-4, 2e-4);
        let apart = |d: f64| Across {
            disagreement_m: d,
            across: [0.0, 1.0],
            sigma_windows_m: 2e-4,
            sigma_plane_m: 4e-4,
        };
        assert_eq!(fused(&edge, &apart(5e-3), 1.0), edge);
        let near = fused(&edge, &apart(1e-3), 1.0);
        assert!((near.from_from_to.y - 0.2e-3).abs() < 1e-9, "{near:?}");
    }

    #[test]
    fn each_level_s_edges_take_their_own_scale_and_an_edge_without_a_plane_registration_stays() {
        // Frames 0..=40 along x, half a metre apart: pairs (k, k + 1), the first twenty
        // on level 0, whose windows are off across by ±2 mm though they say 0.2 mm, the
        // rest on level 1, whose windows are right; the plane is right on both and says
        // 0.5 mm. The last pair has no registration on the plane.
        let frames = 41;
        let poses: Vec<Option<Pose2>> = (0..frames)
            .map(|k| Some(Pose2::new(0.5 * k as f64, 0.0, 0.0)))
            .collect();
        let level_of: Vec<usize> = (0..frames).map(|k| usize::from(k >= 20)).collect();
        let pairs: Vec<Pair> = (0..frames - 1)
            .map(|k| Pair {
                from: k,
                to: k + 1,
                loop_closure: false,
            })
            .collect();
        let measured: Vec<PairWindows> = (0..pairs.len())
            .map(|k| PairWindows {
                pair_index: k,
                centre: [0.5 * k as f64 + 0.25, 0.0],
                cameras: [[0.5 * k as f64, 0.0], [0.5 * (k + 1) as f64, 0.0]],
                windows: Vec::new(),
            })
            .collect();
        let mut plane: Vec<Registration> = pairs
            .iter()
            .map(|&pair| Registration {
                pair,
                ..registration(Pose2::new(0.5, 0.0, 0.0), 3e-3, 5e-4)
            })
            .collect();
        let last = plane.len() - 1;
        plane[last].pair = Pair {
            from: 99,
            to: 100,
            loop_closure: false,
        };
        let windows_off = |k: usize| {
            if k < 20 {
                2e-3 * if k.is_multiple_of(2) { 1.0 } else { -1.0 }
            } else {
                0.0
            }
        };
        let mut edges: Vec<Registration> = pairs
            .iter()
            .enumerate()
            .map(|(k, &pair)| Registration {
                pair,
                ..registration(Pose2::new(0.5, windows_off(k), 0.0), 2e-4, 2e-4)
            })
            .collect();
        let before = edges.clone();
        fuse(&mut edges, &plane, &measured, &poses, &level_of);
        for (k, (e, b)) in edges.iter().zip(&before).enumerate() {
            if k < 20 {
                // Scaled to about 2 mm, the plane's 0.5 mm takes nearly all the weight.
                assert!(e.from_from_to.y.abs() < 0.2e-3, "{k}: {e:?}");
                assert!(
                    e.sigma_across_m > 4e-4 && e.sigma_across_m < 5e-4,
                    "{k}: {e:?}"
                );
            } else if k < last {
                // Right and as sure as they say: the windows keep most of the weight
                // (the plane agrees, so nothing moves).
                assert_eq!(e.from_from_to.y, 0.0, "{k}");
                assert!(e.sigma_across_m < 2e-4, "{k}: {e:?}");
            } else {
                assert_eq!(e, b);
            }
            // Moved across the windows' own baseline, a few thousandths of a radian off
            // x: along it by less than a hundredth of a millimetre.
            assert!((e.from_from_to.x - 0.5).abs() < 1e-5, "{k}: {e:?}");
            assert_eq!(e.sigma_m, 2e-4, "{k}");
        }
    }
}
