//! Colour maps for pictures of scalar layers (weight, likelihood, score surfaces, and the
//! back's relief, signed).

/// Viridis (perceptually uniform, colour-blind safe), `t` clamped to `[0, 1]`.
pub fn viridis(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|k| (a[k] + (b[k] - a[k]) * f).round() as u8)
}

/// A diverging map for signed values (the back's height over its plane): blue below,
/// white at 0, red above; `t` in `[-1, 1]`, clamped.
pub fn diverging(t: f64) -> [u8; 3] {
    const LOW: [f64; 3] = [33.0, 102.0, 172.0];
    const MID: [f64; 3] = [247.0, 247.0, 247.0];
    const HIGH: [f64; 3] = [178.0, 24.0, 43.0];
    let t = if t.is_finite() {
        t.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let (end, f) = if t < 0.0 { (LOW, -t) } else { (HIGH, t) };
    [0, 1, 2].map(|k| (MID[k] + (end[k] - MID[k]) * f).round() as u8)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_diverging_map_is_white_at_zero_and_clamps() {
        assert_eq!(super::diverging(0.0), [247, 247, 247]);
        assert_eq!(super::diverging(-1.0), [33, 102, 172]);
        assert_eq!(super::diverging(3.0), [178, 24, 43]);
        assert_eq!(super::diverging(f64::NAN), [247, 247, 247]);
    }

    #[test]
    fn ends_and_clamping() {
        assert_eq!(super::viridis(0.0), [68, 1, 84]);
        assert_eq!(super::viridis(1.0), [253, 231, 37]);
        assert_eq!(super::viridis(7.0), [253, 231, 37]);
        assert_eq!(super::viridis(f64::NAN), [68, 1, 84]);
    }
}
