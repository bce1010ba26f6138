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

/// The reference poses of `survey` with `params`, from its own anchors, no reviews and
/// no progress, remembering nothing.
pub fn solve_poses(
    survey: &timtam_core::Survey,
    params: &timtam_core::params::Params,
) -> timtam_core::anchors::ReferencePoses {
    timtam_core::pipeline::solve_poses(
        survey,
        &survey.all_anchors(),
        &Default::default(),
        &Default::default(),
        params,
        &|_, _, _| {},
        &std::sync::atomic::AtomicBool::new(false),
        None,
    )
}

/// Runs a Python `script` with `args` and reads the JSON it prints; `None` where it
/// prints `MISSING` (a module it needs is not installed), fails or prints nothing (its
/// stderr is shown).
pub fn python_json(script: &str, args: &[&std::path::Path]) -> Option<serde_json::Value> {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() || text == "MISSING" || text.is_empty() {
        eprintln!("{}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    serde_json::from_str(&text).ok()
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

/// Per entity under `prefix`: the mesh vertices' heights and the albedo textures'
/// `(width, height, colour model)`, decoded by Rerun's own decoder.
pub type MeshFacts = std::collections::BTreeMap<String, (Vec<f32>, Vec<(u32, u32, String)>)>;

pub fn rrd_meshes(path: &std::path::Path, prefix: &str) -> MeshFacts {
    use re_sdk_types::archetypes::Mesh3D;
    use re_sdk_types::components::{ImageFormat, Position3D};
    let file = std::io::BufReader::new(std::fs::File::open(path).expect("the recording opens"));
    let mut out = MeshFacts::new();
    for msg in re_log_encoding::DecoderApp::decode_lazy(file) {
        let msg = msg.expect("decodes");
        let re_sdk::log::LogMsg::ArrowMsg(_, arrow) = msg else {
            continue;
        };
        let chunk = re_sdk::log::Chunk::from_arrow_msg(&arrow).expect("a chunk");
        let entity = chunk.entity_path().to_string();
        if !entity.starts_with(prefix) {
            continue;
        }
        let facts = out.entry(entity).or_default();
        for row in
            chunk.iter_component::<Position3D>(Mesh3D::descriptor_vertex_positions().component)
        {
            facts.0.extend(row.iter().map(|p| p.0.z()));
        }
        for row in chunk
            .iter_component::<ImageFormat>(Mesh3D::descriptor_albedo_texture_format().component)
        {
            facts.1.extend(
                row.iter()
                    .map(|f| (f.0.width, f.0.height, format!("{:?}", f.0.color_model))),
            );
        }
    }
    out
}
