#![no_main]
timtam_fuzz::fuzz_target_for!("graph_g2o");
