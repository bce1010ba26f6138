use std::time::Instant;
use timtam_core::Pose2;
use timtam_core::preprocess::*;
fn main() {
    let (camera, frames) = timtam_core::simulate::render_drift_frames(7, 8, 0.5);
    let table = ProjectionTable::new(&camera, 0.04);
    let n = 200;
    let t = Instant::now();
    let mut patches = Vec::new();
    for i in 0..n {
        patches.push(warp_to_mosaic(
            &frames[i % 8],
            &table,
            &Pose2::new(i as f64 * 0.5, 0.0, 0.01 * i as f64),
            0.01,
        ));
    }
    let warp = t.elapsed().as_secs_f64() / n as f64;
    let px = patches[0].rect.width * patches[0].rect.height;
    let t = Instant::now();
    let mut norm = Vec::new();
    for p in &patches {
        norm.push(patch_normalise(
            &p.value,
            &p.valid,
            p.rect.width as usize,
            p.rect.height as usize,
            21,
            2.0,
        ));
    }
    let nt = t.elapsed().as_secs_f64() / n as f64;
    let mut level = timtam_core::mosaic::LevelMosaic::new(
        None,
        0.01,
        10.0,
        timtam_core::mosaic::TileStore::in_memory(256, 100000),
    );
    let prepared: Vec<PreparedFrame> = patches
        .into_iter()
        .zip(norm)
        .map(|(p, v)| PreparedFrame {
            rect: p.rect,
            value: v,
            valid: p.valid,
        })
        .collect();
    let t = Instant::now();
    for p in &prepared {
        level.add_frame(p).unwrap();
    }
    let at = t.elapsed().as_secs_f64() / n as f64;
    let valid: usize = prepared[0].valid.iter().map(|&v| v as usize).sum();
    println!(
        "patch {}x{} = {px} px ({valid} valid): warp {:.2} ms, normalise {:.2} ms, add {:.2} ms",
        prepared[0].rect.width,
        prepared[0].rect.height,
        warp * 1e3,
        nt * 1e3,
        at * 1e3
    );
}
