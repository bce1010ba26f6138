//! The mosaic is faithful: reference poses from anchors match ground truth, and the
//! built mosaic matches the simulator's true ceiling after the same normalisation.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use timtam_core::Role;
use timtam_core::anchors::{AdjustmentNoise, solve_reference_poses};
use timtam_core::grid::pixel_centre_in_world;
use timtam_core::params::Params;
use timtam_core::pipeline::build_in_memory;
use timtam_core::preprocess::patch_normalise;
use timtam_core::simulate::mine::Mine;
use timtam_core::simulate::{SimConfig, level_ceiling, simulate};
use timtam_core::survey::{ImageCheck, Survey};

#[test]
fn anchored_reference_poses_within_5cm_rms_on_the_default_simulation() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        &SimConfig {
            render_images: false,
            ..SimConfig::default()
        },
        dir.path(),
    )
    .expect("simulates");
    let survey = Survey::load_with(dir.path(), ImageCheck::None).expect("loads");
    let poses = solve_reference_poses(
        &survey.frames,
        &survey.all_anchors(),
        &AdjustmentNoise::default(),
    );
    let (mut sq, mut n, mut odo_sq) = (0.0, 0usize, 0.0);
    for (f, p) in survey.frames.iter().zip(&poses.world_from_vehicle) {
        if f.role != Role::Reference {
            continue;
        }
        let (p, gt) = (
            p.expect("every reference frame has a pose"),
            f.gt.expect("gt"),
        );
        sq += p.distance(&gt).powi(2);
        odo_sq += f.odom.expect("odom").distance(&gt).powi(2);
        n += 1;
    }
    let rms = (sq / n as f64).sqrt();
    let odo_rms = (odo_sq / n as f64).sqrt();
    println!("reference poses: {n} frames, RMS {rms:.4} m (raw odometry {odo_rms:.2} m)");
    assert!(rms < 0.05, "RMS {rms} m");
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn mosaic_matches_the_true_ceiling() {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig {
        seed: 11,
        length_m: 20.0,
        ..SimConfig::default()
    };
    simulate(&config, dir.path()).expect("simulates");
    let survey = Survey::load(dir.path()).expect("loads");
    let params = Params::default();
    let (mut built, poses) =
        build_in_memory(&survey, &params, &mut |_| {}, &AtomicBool::new(false)).expect("builds");
    if let Some(e) = timtam_core::pipeline::reference_pose_error(&survey, &poses) {
        println!(
            "reference poses: {:.1} mm RMS, {:.1} mm max from the truth",
            e.rms * 1e3,
            e.max * 1e3
        );
    }
    let r = params.mosaic.resolution_m;
    for level in built.levels.iter_mut() {
        let name = level.level.clone().expect("named level");
        let bounds = level.bounds;
        let (m, v, wt) = level.read_rect(bounds).expect("reads");
        let ceiling = level_ceiling(&config, &name, None);
        let mine = Mine::new(config.length_m);
        // The ceiling proper: inside the gallery walls (beyond them the camera sees
        // walls, not the ceiling plane) and off the strips where the cable runs hang
        // below it and cast their shadows.
        let on_ceiling = |p: [f64; 2]| {
            mine.level_galleries(&name).any(|g| {
                let (along, lateral) = g.local(p);
                along > 0.0 && along < g.length() && lateral.abs() < g.width_m / 2.0 - 0.5
            }) && !mine.level_galleries(&name).any(|g| {
                let (along, lateral) = g.local(p);
                along > -0.5 && along < g.length() + 0.5 && (lateral - 1.6).abs() < 0.3
            })
        };
        let (w, h) = (bounds.width as usize, bounds.height as usize);
        let mut truth = vec![0.0f32; w * h];
        let mut ceiling_mask = vec![false; w * h];
        for row in 0..h {
            for col in 0..w {
                if v[row * w + col] != 0 {
                    let p =
                        pixel_centre_in_world(bounds.c0 + col as i64, bounds.q0 + row as i64, r);
                    truth[row * w + col] = (ceiling.albedo(p[0], p[1], r) * 255.0) as f32;
                    ceiling_mask[row * w + col] = on_ceiling(p);
                }
            }
        }
        let truth = patch_normalise(
            &truth,
            &v,
            w,
            h,
            params.mosaic.l_patch as usize,
            params.mosaic.gamma_r as f32,
        );
        let rho_where = |keep: &dyn Fn(usize) -> bool| {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for i in (0..w * h).filter(|&i| v[i] != 0 && keep(i)) {
                a.push(m[i] as f64);
                b.push(truth[i] as f64);
            }
            (correlation(&a, &b), a.len())
        };
        let (all, n_all) = rho_where(&|_| true);
        let (ceil, n_ceil) = rho_where(&|i| ceiling_mask[i]);
        let (agreed, n_agreed) = rho_where(&|i| ceiling_mask[i] && wt[i] >= 3);
        println!(
            "level {name}: correlation with the true ceiling {all:.3} over all {n_all} valid pixels, \
             {ceil:.3} over the {n_ceil} on the ceiling proper, {agreed:.3} over the {n_agreed} of those with W >= 3"
        );
        // Measured with registration (the default): 0.894 / 0.90 (L1 / L2) over W >= 3;
        // 0.902 / 0.904 with odometry and anchors alone. The simulated back has
        // centimetres of relief, so the motion the images show on the assumed plane is
        // off by a few tenths of a percent, and the registered poses are a little
        // further from the truth on this gently driven run (4.9 against 4.3 mm RMS).
        assert!(agreed >= 0.885, "level {name}: correlation {agreed}");
        assert!(ceil >= 0.87 && all >= 0.65, "level {name}: {ceil}, {all}");
    }
}
