#![no_main]
timtam_fuzz::fuzz_target_for!("exclusions_csv");
