#![no_main]
timtam_fuzz::fuzz_target_for!("masks_geojson");
