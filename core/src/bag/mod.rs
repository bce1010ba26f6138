//! ROS 2 bags in: an MCAP file, a rosbag2 folder (`metadata.yaml` beside its `*.mcap`
//! or `*.db3` files) or a lone `*.db3`, read streaming and turned into a survey log
//! ([`import::import_bag`], spec 3.1). [`cdr`] decodes the few message types a survey
//! needs; [`storage`] reads the two storage formats; `sensors` turns messages into
//! odometry, camera and mount, `images` writes the frames' files.

pub mod cdr;
pub mod fixture;
mod images;
pub mod import;
mod sensors;
pub mod storage;

pub use import::{ImportOptions, ImportProgress, ImportReport, Problem, import_bag};
pub use storage::{ReadEnd, StorageFile};

use std::path::{Path, PathBuf};

/// Why a bag could not be read or imported.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{}: {error}", .path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {why}", .path.display())]
    Storage { path: PathBuf, why: String },
    #[error("{}: {why}", .path.display())]
    NotABag { path: PathBuf, why: String },
    /// A topic is missing, ambiguous or of the wrong type; the message says which flag
    /// picks it.
    #[error("{0}")]
    Topic(String),
    /// A message the survey cannot do without (the camera, the mount) is unusable.
    #[error("{topic} at {stamp}: {why}")]
    Message {
        topic: String,
        stamp: String,
        why: String,
    },
    #[error("no frame could be imported: {0}")]
    NothingImported(String),
    #[error(transparent)]
    Format(#[from] crate::error::FormatError),
    #[error("cancelled")]
    Cancelled,
}

impl BagError {
    fn io(path: &Path, error: std::io::Error) -> BagError {
        BagError::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}

/// A topic of a bag: its name, message type (`sensor_msgs/msg/Image`), serialisation
/// (`cdr`) and message count.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Topic {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub encoding: String,
    pub count: u64,
}

/// An opened bag: its storage files in recording order, and what was odd about it.
#[derive(Clone, Debug)]
pub struct Bag {
    pub path: PathBuf,
    pub files: Vec<StorageFile>,
    /// The bytes of all storage files together (progress is measured against it).
    pub total_bytes: u64,
    /// Not fatal: a folder without `metadata.yaml` (rosbag2 writes it last, so a killed
    /// recording lacks it).
    pub warnings: Vec<String>,
}

/// The number a rosbag2 split file ends with (`run_0.mcap`, `run_12.db3`), for order.
fn split_index(path: &Path) -> u64 {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    let digits: String = stem
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    digits.parse().unwrap_or(0)
}

fn storage_of(path: &Path) -> Option<StorageFile> {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("mcap") => Some(StorageFile::Mcap(path.to_path_buf())),
        Some(e) if e.eq_ignore_ascii_case("db3") => Some(StorageFile::Sqlite(path.to_path_buf())),
        _ => None,
    }
}

/// Whether `path` looks like a bag a user may mean (for drag-and-drop): an `.mcap` or
/// `.db3` file, or a folder with `metadata.yaml` or such files.
pub fn looks_like_bag(path: &Path) -> bool {
    if path.is_dir() {
        path.join("metadata.yaml").is_file()
            || std::fs::read_dir(path)
                .is_ok_and(|entries| entries.flatten().any(|e| storage_of(&e.path()).is_some()))
    } else {
        storage_of(path).is_some()
    }
}

impl Bag {
    /// Opens an MCAP or `.db3` file, or a rosbag2 folder.
    pub fn open(path: &Path) -> Result<Bag, BagError> {
        let mut warnings = Vec::new();
        let files = if path.is_dir() {
            let entries = std::fs::read_dir(path).map_err(|e| BagError::io(path, e))?;
            let mut files: Vec<StorageFile> = entries
                .flatten()
                .filter_map(|e| storage_of(&e.path()))
                .collect();
            files.sort_by_key(|f| (split_index(f.path()), f.path().to_path_buf()));
            if files.is_empty() {
                return Err(BagError::NotABag {
                    path: path.to_path_buf(),
                    why: "the folder holds no *.mcap or *.db3 file".into(),
                });
            }
            if !path.join("metadata.yaml").is_file() {
                warnings.push(format!(
                    "{}: no metadata.yaml (rosbag2 writes it when a recording ends: this one may have been killed); reading the storage files as they are",
                    path.display()
                ));
            }
            files
        } else {
            match storage_of(path) {
                Some(f) => vec![f],
                None if path.exists() => {
                    return Err(BagError::NotABag {
                        path: path.to_path_buf(),
                        why: "not an .mcap or .db3 file, nor a rosbag2 folder".into(),
                    });
                }
                None => {
                    return Err(BagError::io(
                        path,
                        std::io::Error::from(std::io::ErrorKind::NotFound),
                    ));
                }
            }
        };
        let mut total_bytes = 0;
        for f in &files {
            let meta = std::fs::metadata(f.path()).map_err(|e| BagError::io(f.path(), e))?;
            total_bytes += meta.len();
        }
        Ok(Bag {
            path: path.to_path_buf(),
            files,
            total_bytes,
            warnings,
        })
    }

    /// Every topic with its type and message count (from the MCAP summary where there
    /// is one, else by reading the bag through), by name, and how the reading ended.
    pub fn topics(&self) -> Result<(Vec<Topic>, ReadEnd), BagError> {
        let mut all: Vec<Topic> = Vec::new();
        let mut end = ReadEnd::Complete;
        for file in &self.files {
            let (topics, file_end) = storage::topics(file)?;
            for t in topics {
                match all
                    .iter_mut()
                    .find(|a| a.name == t.name && a.type_name == t.type_name)
                {
                    Some(a) => a.count += t.count,
                    None => all.push(t),
                }
            }
            if end == ReadEnd::Complete {
                end = file_end;
            }
        }
        all.sort_by(|a, b| (&a.name, &a.type_name).cmp(&(&b.name, &b.type_name)));
        Ok((all, end))
    }
}
