//! Whether an alignment is the pair's only good explanation: the search window's
//! shifts scanned on the coarsest level (where Gauss–Newton starts), and the best other
//! minima in it descended and compared with the fit ([`Rival::confidence`]).

use super::{FrameGrids, LEVELS, LevelFit, MIN_PIXELS, Placement, Warp};

/// `1 - ZNCC` of the template and the image at `warp` on level `k`; `None` where
/// under half of the template's pixels land on the image.
pub(super) fn zncc_cost(
    template: &FrameGrids,
    image: &FrameGrids,
    k: usize,
    warp: &Warp,
) -> Option<f64> {
    let t = &template.templates[k];
    let level = &image.levels[k];
    let place = Placement::new(warp, level, template.pivot());
    let (mut n, mut st, mut ss, mut stt, mut sss, mut sts) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    // Sampled a block at a time, eight lanes at a time ([`super::simd::sample_many`]).
    const BLOCK: usize = 64;
    let (mut samples, mut seen) = ([0f32; BLOCK], [false; BLOCK]);
    let len = t.x.len().min(t.y.len()).min(t.t.len());
    for from in (0..len).step_by(BLOCK) {
        let m = BLOCK.min(len - from);
        super::simd::sample_many(
            &place,
            level,
            &t.x[from..from + m],
            &t.y[from..from + m],
            &mut samples[..m],
            &mut seen[..m],
        );
        for k in (0..m).filter(|&k| seen[k]) {
            let (tv, sv) = (t.t[from + k] as f64, samples[k] as f64);
            n += 1.0;
            st += tv;
            ss += sv;
            stt += tv * tv;
            sss += sv * sv;
            sts += tv * sv;
        }
    }
    if n < (t.x.len() as f64 / 2.0).max(20.0) {
        return None;
    }
    let (vt, vs) = (stt - st * st / n, sss - ss * ss / n);
    if vt <= 1e-9 || vs <= 1e-9 {
        return Some(1.0);
    }
    Some(1.0 - (sts - st * ss / n) / (vt * vs).sqrt())
}

/// What [`rival`] found: the alignment's own cost and the best distinct other minimum's,
/// on the same level.
#[derive(Clone, Copy, Debug)]
pub struct Rival {
    pub best_cost: f64,
    pub rival_cost: f64,
}

/// Added to both costs of [`Rival::confidence`]: a rival that matches within a few
/// hundredths of a perfect match (`1 - ZNCC`) is as good as the fit whatever the fit's
/// own cost, so that a near-zero cost (frames without noise, a ceiling of ribs one
/// period apart) does not look infinitely better than another near-zero one. Real
/// pairs' fits cost 0.005–0.05 and their rivals 0.2–0.9.
pub const RIVAL_COST_FLOOR: f64 = 0.15;

impl Rival {
    /// `1 - (best + floor) / (rival + floor)`, as the search's ratio.
    pub fn confidence(&self) -> f64 {
        let (best, rival) = (
            self.best_cost.max(0.0) + RIVAL_COST_FLOOR,
            self.rival_cost.max(0.0) + RIVAL_COST_FLOOR,
        );
        1.0 - best / rival
    }
}

/// The search window's shifts on the coarsest level: `half_m` along and across the
/// image vehicle's `heading` around `centre`, a coarse pixel apart, each with its cost
/// (`1 - ZNCC`), best first. The best is where Gauss–Newton starts; the others are the
/// rivals it must beat.
pub fn scan(
    template: &FrameGrids,
    image: &FrameGrids,
    centre: &Warp,
    heading: f64,
    half_m: [f64; 2],
) -> Vec<(f64, Warp)> {
    let top = LEVELS - 1;
    let r = image.levels[top].r;
    let (u, v) = (
        [heading.cos(), heading.sin()],
        [-heading.sin(), heading.cos()],
    );
    let (na, nt) = (
        (half_m[0] / r).floor() as i64,
        (half_m[1] / r).floor() as i64,
    );
    let mut cells: Vec<(f64, Warp)> = Vec::new();
    for i in -na..=na {
        for j in -nt..=nt {
            let (a, b) = (i as f64 * r, j as f64 * r);
            let w = Warp {
                l: centre.l,
                t: [
                    centre.t[0] + a * u[0] + b * v[0],
                    centre.t[1] + a * u[1] + b * v[1],
                ],
            };
            if let Some(cost) = zncc_cost(template, image, top, &w) {
                cells.push((cost, w));
            }
        }
    }
    cells.sort_by(|a, b| a.0.total_cmp(&b.0));
    cells
}

/// The strongest other explanation of the pair than the alignment `aligned`, among the
/// window's `cells` ([`scan`]): the best three cells a coarse pixel or more from it
/// descended to their own minimum on the coarsest level and the one below, those that
/// fall back into its basin dropped, and the rest compared with it there. `None` where the
/// alignment's own cost cannot be computed.
pub fn rival(
    template: &FrameGrids,
    image: &FrameGrids,
    cells: &[(f64, Warp)],
    aligned: &Warp,
) -> Option<Rival> {
    let top = LEVELS - 1;
    let below = top - 1;
    let r = image.levels[top].r;
    let distance = |w: &Warp| (w.t[0] - aligned.t[0]).hypot(w.t[1] - aligned.t[1]);
    let same_basin = 0.5 * image.levels[below].r;
    let far: Vec<&(f64, Warp)> = cells
        .iter()
        .filter(|(_, w)| distance(w) >= 0.99 * r)
        .collect();
    let mut rival: Option<f64> = None;
    for &&(_, start) in far.iter().take(3) {
        let Some(descended) = descend(template, image, start, top) else {
            continue;
        };
        if distance(&descended) < same_basin {
            continue;
        }
        if let Some(cost) = zncc_cost(template, image, below, &descended)
            && rival.is_none_or(|c| cost < c)
        {
            rival = Some(cost);
        }
    }
    match rival {
        Some(rival_cost) => Some(Rival {
            best_cost: zncc_cost(template, image, below, aligned)?,
            rival_cost,
        }),
        // Every candidate fell back into the alignment's basin: the best cell outside
        // it stands for the rest of the window.
        None => Some(Rival {
            best_cost: zncc_cost(template, image, top, aligned)?,
            rival_cost: far
                .iter()
                .find(|(_, w)| distance(w) >= 1.5 * r)
                .map_or(1.0, |c| c.0),
        }),
    }
}

/// Rigid iterations on level `k` from `start`, then on the level below, where the
/// rival is compared with the fit (on the coarsest level alone a fine pattern, a
/// ceiling's ribs, can send the descent half a period off).
fn descend(template: &FrameGrids, image: &FrameGrids, start: Warp, k: usize) -> Option<Warp> {
    let mut warp = start;
    for level in [k, k.saturating_sub(1)] {
        let fit = LevelFit::new(template, image, level, &warp, 1);
        if fit.len() < MIN_PIXELS[level] {
            return None;
        }
        let (gain, bias) = fit.photometric()?;
        warp = fit.iterate::<5>(warp, gain, bias, 8, 0.05)?.warp;
    }
    Some(warp)
}
