#![no_main]
timtam_fuzz::fuzz_target_for!("plan_dxf");
