//! The cargo-fuzz side of `timtam_core::fuzz`: one scratch folder per process, and a
//! macro that makes a libFuzzer target of a named `Target`.

use std::sync::OnceLock;
use timtam_core::fuzz::{Scratch, Target};

/// The process's scratch folder (a fixture survey and map), made on first use.
pub fn scratch() -> &'static Scratch {
    static SCRATCH: OnceLock<(tempfile::TempDir, Scratch)> = OnceLock::new();
    let (_, scratch) = SCRATCH.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let scratch = Scratch::new(dir.path()).expect("the fuzz fixture builds");
        (dir, scratch)
    });
    scratch
}

/// Runs the target named `name` on one input.
pub fn run(name: &str, data: &[u8]) {
    let target = Target::from_name(name).expect("a known target");
    let _ = scratch().run(target, data);
}

#[macro_export]
macro_rules! fuzz_target_for {
    ($name:literal) => {
        libfuzzer_sys::fuzz_target!(|data: &[u8]| {
            $crate::run($name, data);
        });
    };
}
