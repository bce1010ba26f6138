//! Helpers shared by the workspace-level integration tests.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The bundled sample survey.
pub fn sample_survey() -> PathBuf {
    repo_root().join("assets").join("sample-survey")
}

/// The default parameters with the frames' registration off, for the tests that are not
/// about it: registering the sample's 213 pairs is most of a build's time. The
/// registration is tested in `register.rs`, and with the defaults wherever a test
/// measures a map's accuracy.
pub fn params_without_registration() -> timtam_core::params::Params {
    let mut params = timtam_core::params::Params::default();
    // No pair is registered without neighbours (loop pairs included).
    params.register.neighbours = 0;
    params
}

/// Every file below `root`, relative, sorted, with its bytes.
pub fn tree_bytes(root: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("readable folder").flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path
                    .strip_prefix(root)
                    .expect("below root")
                    .display()
                    .to_string();
                out.push((rel, std::fs::read(&path).expect("readable file")));
            }
        }
    }
    out.sort();
    out
}

/// Copies the folder `from` (with its subfolders) to `to`.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).expect("creates the copy");
    for entry in std::fs::read_dir(from).expect("readable folder").flatten() {
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if src.is_dir() {
            copy_dir(&src, &dst);
        } else {
            std::fs::copy(&src, &dst).expect("copies");
        }
    }
}
