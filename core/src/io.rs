//! Small file-system helpers: atomic writes (temporary file, then rename) so that a
//! failed or interrupted save never leaves a half-written file behind.

use crate::error::{FormatError, Result, shorten};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder is written,
/// flushed and renamed over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |file| file.write_all(bytes))
}

/// Like [`write_atomic`], with the content produced by a writer callback.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        write(&mut file)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        // The temporary file is ours: remove it so a failed save leaves nothing behind.
        let _ = std::fs::remove_file(&tmp);
        return Err(FormatError::io(path, e));
    }
    Ok(())
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// A path from a file (an image of `frames.csv`, a layer of `map.json`) checked to stay
/// inside the folder it is relative to: relative, and no `..` climbing above that
/// folder (`a/../b` is fine). The check is on the text; symbolic links inside the folder
/// are followed, the user's own business. Returns the path with `.` and `a/..` folded.
pub fn contained(path: &str) -> std::result::Result<PathBuf, String> {
    use std::path::Component;
    let mut parts: Vec<&std::ffi::OsStr> = Vec::new();
    for c in Path::new(path).components() {
        match c {
            Component::Normal(p) => parts.push(p),
            Component::CurDir => {}
            Component::ParentDir => {
                if parts.pop().is_none() {
                    return Err(format!("`{}` leaves its folder", shorten(path, 80)));
                }
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(format!(
                    "`{}` is absolute: paths must be relative to the folder",
                    shorten(path, 80)
                ));
            }
        }
    }
    if parts.is_empty() {
        return Err(format!("`{}` names no file", shorten(path, 80)));
    }
    Ok(parts.iter().collect())
}

/// Creates a folder and its parents, with the error naming it.
pub fn create_dir_all(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| FormatError::io(path, e))
}

/// A folder being written as a whole before it replaces `target` (see
/// [`FolderTransaction::commit`]): a sibling of `target` named
/// `.NAME.staging-PID`, so the swap is a rename within one folder.
#[derive(Debug)]
pub struct FolderTransaction {
    target: PathBuf,
    staging: PathBuf,
}

/// Prefixes of the siblings a transaction leaves for a moment (`.NAME.staging-PID`,
/// `.NAME.old-PID`); those of processes no longer running are removed by the next one.
const STAGING: &str = "staging";
const OLD: &str = "old";

impl FolderTransaction {
    /// Starts replacing `target` (which need not exist): removes what killed earlier
    /// transactions on it left behind, and creates the empty staging folder.
    pub fn begin(target: &Path) -> Result<FolderTransaction> {
        let target = resolve_target(target)?;
        remove_stale_siblings(&target);
        let staging = sibling(&target, STAGING, std::process::id());
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| FormatError::io(&staging, e))?;
        }
        create_dir_all(&staging)?;
        Ok(FolderTransaction { target, staging })
    }

    /// The folder to write the new content into.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The folder that will be replaced (symbolic links resolved).
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Hard-links (or copies, where linking fails) into the staging folder every entry
    /// of the current `target` for which `keep` is true and that the new content does
    /// not have: files of the user's that live beside the replaced content survive it.
    pub fn carry_over(&self, keep: impl Fn(&str) -> bool) -> Result<()> {
        let Ok(entries) = std::fs::read_dir(&self.target) else {
            return Ok(());
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let to = self.staging.join(&name);
            if keep(&name) && !to.exists() {
                link_tree(&entry.path(), &to)?;
            }
        }
        Ok(())
    }

    /// Puts the staged folder in place of `target`. Where `target` exists, the two are
    /// exchanged in one atomic step where the system can (Linux `renameat2`): a reader,
    /// or a process killed at any moment, sees all of the old content or all of the
    /// new. Elsewhere each entry is moved over in turn, the old folders parked until the
    /// new ones are in place. The old content is then removed.
    pub fn commit(self) -> Result<()> {
        let (target, staging) = (self.target.clone(), self.staging.clone());
        if !target.exists() {
            return std::fs::rename(&staging, &target).map_err(|e| FormatError::io(&target, e));
        }
        match exchange(&staging, &target) {
            Ok(()) => {
                // `staging` now holds the old content: rename it out of the way first,
                // so a kill during the removal leaves a stale `old` sibling only.
                let old = sibling(&target, OLD, std::process::id());
                let doomed = if std::fs::rename(&staging, &old).is_ok() {
                    old
                } else {
                    staging
                };
                // Best effort: the new content is in place whatever happens here, and
                // the next transaction removes what is left.
                let _ = std::fs::remove_dir_all(&doomed);
                Ok(())
            }
            Err(_) => move_entries_over(&staging, &target),
        }
    }
}

impl Drop for FolderTransaction {
    fn drop(&mut self) {
        // Not committed: the staged content is scratch. Best effort; the next
        // transaction on the same folder removes what is left.
        let _ = std::fs::remove_dir_all(&self.staging);
    }
}

/// `target` made absolute with symbolic links of an existing folder resolved, so the
/// swap replaces the real folder.
fn resolve_target(target: &Path) -> Result<PathBuf> {
    let absolute = std::path::absolute(target).map_err(|e| FormatError::io(target, e))?;
    let resolved = if absolute.exists() {
        std::fs::canonicalize(&absolute).map_err(|e| FormatError::io(target, e))?
    } else {
        absolute
    };
    if resolved.file_name().is_none() || resolved.parent().is_none() {
        return Err(FormatError::invalid(
            crate::error::Location::file(target),
            "cannot replace a file-system root",
        ));
    }
    if let Some(parent) = resolved.parent() {
        create_dir_all(parent)?;
    }
    Ok(resolved)
}

fn sibling(target: &Path, kind: &str, pid: u32) -> PathBuf {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    target.with_file_name(format!(".{name}.{kind}-{pid}"))
}

/// Removes the staging and old siblings of `target` whose process is not running.
fn remove_stale_siblings(target: &Path) {
    let (Some(parent), Some(name)) = (target.parent(), target.file_name()) else {
        return;
    };
    let name = name.to_string_lossy();
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&format!(".{name}.")) else {
            continue;
        };
        let pid = [STAGING, OLD]
            .iter()
            .find_map(|kind| rest.strip_prefix(&format!("{kind}-"))?.parse::<u32>().ok());
        if let Some(pid) = pid
            && (pid == std::process::id() || !process_running(pid))
        {
            // Best effort: a folder that cannot be removed now is tried again next time.
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Whether a process with this id runs (Linux: `/proc/PID`; elsewhere assumed not, so
/// stale folders are always cleaned).
fn process_running(pid: u32) -> bool {
    cfg!(target_os = "linux") && Path::new(&format!("/proc/{pid}")).exists()
}

/// Hard-links the tree at `from` to `to` (copying files that cannot be linked,
/// recreating symbolic links).
fn link_tree(from: &Path, to: &Path) -> Result<()> {
    let meta = std::fs::symlink_metadata(from).map_err(|e| FormatError::io(from, e))?;
    if meta.file_type().is_symlink() {
        #[cfg(unix)]
        {
            let link = std::fs::read_link(from).map_err(|e| FormatError::io(from, e))?;
            return std::os::unix::fs::symlink(link, to).map_err(|e| FormatError::io(to, e));
        }
    }
    if meta.is_dir() {
        create_dir_all(to)?;
        for entry in std::fs::read_dir(from)
            .map_err(|e| FormatError::io(from, e))?
            .flatten()
        {
            link_tree(&entry.path(), &to.join(entry.file_name()))?;
        }
        return Ok(());
    }
    if std::fs::hard_link(from, to).is_err() {
        std::fs::copy(from, to).map_err(|e| FormatError::io(to, e))?;
    }
    Ok(())
}

/// Exchanges two folders atomically.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE).map_err(std::io::Error::from)
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> std::io::Result<()> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// Without an atomic exchange: each entry of `staging` replaces the one of `target` in
/// turn (folders parked first, put back if a move fails), then the parked ones go.
fn move_entries_over(staging: &Path, target: &Path) -> Result<()> {
    let parked_root = sibling(target, OLD, std::process::id());
    create_dir_all(&parked_root)?;
    let mut parked: Vec<(PathBuf, PathBuf)> = Vec::new();
    let entries: Vec<_> = std::fs::read_dir(staging)
        .map_err(|e| FormatError::io(staging, e))?
        .flatten()
        .collect();
    let moved = (|| -> Result<()> {
        // Entries of the target the new content lacks are parked too.
        for entry in std::fs::read_dir(target)
            .map_err(|e| FormatError::io(target, e))?
            .flatten()
        {
            let spot = parked_root.join(parked.len().to_string());
            std::fs::rename(entry.path(), &spot).map_err(|e| FormatError::io(&entry.path(), e))?;
            parked.push((spot, entry.path()));
        }
        for entry in &entries {
            let to = target.join(entry.file_name());
            std::fs::rename(entry.path(), &to).map_err(|e| FormatError::io(&to, e))?;
        }
        Ok(())
    })();
    if let Err(e) = moved {
        let mut stranded = Vec::new();
        for (spot, original) in &parked {
            if !original.exists()
                && let Err(back) = std::fs::rename(spot, original)
            {
                stranded.push(format!(
                    "{} (kept at {}: {back})",
                    original.display(),
                    spot.display()
                ));
            }
        }
        if stranded.is_empty() {
            let _ = std::fs::remove_dir_all(&parked_root);
            return Err(e);
        }
        return Err(FormatError::invalid(
            crate::error::Location::file(target),
            format!(
                "{e}; the previous content could not all be put back: {}",
                stranded.join(", ")
            ),
        ));
    }
    // Best effort: the new content is in place; the next transaction removes leftovers.
    let _ = std::fs::remove_dir_all(&parked_root);
    let _ = std::fs::remove_dir_all(staging);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contained_paths_stay_inside_their_folder() {
        assert_eq!(
            contained("images/r1.png"),
            Ok(PathBuf::from("images/r1.png"))
        );
        assert_eq!(contained("./images/../r1.png"), Ok(PathBuf::from("r1.png")));
        for bad in [
            "../outside.png",
            "images/../../x.png",
            "/etc/passwd",
            "",
            ".",
        ] {
            assert!(contained(bad).is_err(), "{bad}");
        }
        assert!(contained("../x").unwrap_err().contains("leaves its folder"));
        assert!(contained("/x").unwrap_err().contains("absolute"));
        let long = "a/".repeat(500) + "../".repeat(501).as_str();
        assert!(contained(&long).unwrap_err().chars().count() < 120);
    }

    fn tree(root: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).unwrap().flatten() {
                let path = entry.path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    let rel = path.strip_prefix(root).unwrap().display().to_string();
                    out.push((rel, std::fs::read(&path).unwrap()));
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn a_transaction_replaces_a_folder_whole_and_keeps_what_it_is_told_to() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("map");
        // A first transaction creates the folder.
        let t = FolderTransaction::begin(&target).unwrap();
        create_dir_all(&t.path().join("L1")).unwrap();
        std::fs::write(t.path().join("L1/old.png"), b"old").unwrap();
        std::fs::write(t.path().join("map.json"), b"1").unwrap();
        t.commit().unwrap();
        std::fs::write(target.join("notes.txt"), b"mine").unwrap();
        // A second replaces it: the old level folder goes, the user's notes stay.
        let t = FolderTransaction::begin(&target).unwrap();
        create_dir_all(&t.path().join("L2")).unwrap();
        std::fs::write(t.path().join("L2/new.png"), b"new").unwrap();
        std::fs::write(t.path().join("map.json"), b"2").unwrap();
        t.carry_over(|name| name == "notes.txt").unwrap();
        t.commit().unwrap();
        assert_eq!(
            tree(&target),
            vec![
                ("L2/new.png".into(), b"new".to_vec()),
                ("map.json".into(), b"2".to_vec()),
                ("notes.txt".into(), b"mine".to_vec()),
            ]
        );
        // Nothing is left beside it.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["map"]);
    }

    #[test]
    fn an_abandoned_transaction_leaves_the_folder_as_it_was_and_stale_ones_are_cleaned() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("map");
        create_dir_all(&target).unwrap();
        std::fs::write(target.join("map.json"), b"1").unwrap();
        let before = tree(&target);
        {
            let t = FolderTransaction::begin(&target).unwrap();
            std::fs::write(t.path().join("map.json"), b"2").unwrap();
            // Dropped without commit (a failed build).
        }
        assert_eq!(tree(&target), before);
        // What a killed process left (a pid that cannot run) goes with the next start.
        let stale = sibling(&target, STAGING, u32::MAX - 1);
        create_dir_all(&stale).unwrap();
        std::fs::write(stale.join("x"), b"x").unwrap();
        let t = FolderTransaction::begin(&target).unwrap();
        assert!(!stale.exists());
        drop(t);
        assert_eq!(tree(&target), before);
    }

    #[test]
    fn moving_entries_over_without_an_exchange_gives_the_same_folder() {
        let dir = tempfile::tempdir().unwrap();
        let (staging, target) = (dir.path().join("s"), dir.path().join("t"));
        create_dir_all(&staging.join("L1")).unwrap();
        create_dir_all(&target.join("L9")).unwrap();
        std::fs::write(staging.join("L1/a"), b"a").unwrap();
        std::fs::write(staging.join("map.json"), b"2").unwrap();
        std::fs::write(target.join("map.json"), b"1").unwrap();
        std::fs::write(target.join("L9/z"), b"z").unwrap();
        move_entries_over(&staging, &target).unwrap();
        assert_eq!(
            tree(&target),
            vec![
                ("L1/a".into(), b"a".to_vec()),
                ("map.json".into(), b"2".to_vec())
            ]
        );
        assert!(!staging.exists());
    }
}
