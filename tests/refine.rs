//! Refinement of query poses against the mosaic (`paper_sad` pyramid search) on the
//! bundled sample survey.

use std::sync::atomic::AtomicBool;
use timtam_core::params::Params;
use timtam_core::pipeline::build_in_memory;
use timtam_core::refine::{RefineMap, SearchOptions, refine};
use timtam_core::{Role, Survey};

#[test]
fn refinement_reduces_the_error_of_simulated_coarse_estimates() {
    let survey = Survey::load(&timtam_tests::sample_survey()).expect("sample loads");
    let params = Params::default();
    let (mut built, _) =
        build_in_memory(&survey, &params, &mut |_| {}, &AtomicBool::new(false)).expect("builds");
    let map = RefineMap::from_built(&mut built, params.mosaic.resolution_m).expect("layers");
    let (mut coarse_sum, mut final_sum, mut refined_sum, mut n, mut applied, mut harmful) =
        (0.0, 0.0, 0.0, 0, 0, 0);
    for f in survey.frames.iter().filter(|f| f.role == Role::Query) {
        let (Some(coarse), Some(gt)) = (f.coarse, f.gt) else {
            continue;
        };
        let Some(level) = map.level(&f.level) else {
            continue;
        };
        let image = timtam_core::imageio::load_gray(&survey.image_path(f)).expect("decodes");
        let result = refine(
            level,
            map.resolution_m,
            &image,
            survey.camera(f),
            coarse,
            &params.refine,
            &params.mosaic,
            SearchOptions::default(),
        );
        let (ec, ef, er) = (
            coarse.distance(&gt),
            result.final_pose.distance(&gt),
            result.refined.distance(&gt),
        );
        println!(
            "{}: coarse {ec:.3} m, refined {er:.3} m, applied {} (confidence {:.3}, score {:.1})",
            f.frame_id, result.applied, result.confidence, result.score
        );
        coarse_sum += ec;
        final_sum += ef;
        refined_sum += er;
        n += 1;
        applied += result.applied as usize;
        harmful += (result.applied && ef > ec) as usize;
    }
    let n = n as f64;
    println!(
        "{n} queries: mean coarse {:.3} m, refined {:.3} m, final {:.3} m, {applied} applied, {harmful} harmful",
        coarse_sum / n,
        refined_sum / n,
        final_sum / n
    );
    assert!(
        final_sum < 0.2 * coarse_sum,
        "mean error reduction below 80%"
    );
    assert_eq!(harmful, 0, "no refinement applied makes a query worse");
    assert!(
        refined_sum / n < 0.05,
        "the best fit lands within centimetres"
    );
}
