#![no_main]
timtam_fuzz::fuzz_target_for!("access_points_csv");
