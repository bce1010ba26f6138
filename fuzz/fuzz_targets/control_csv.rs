#![no_main]
timtam_fuzz::fuzz_target_for!("control_csv");
