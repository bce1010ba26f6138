//! Errors for reading and writing timtam's files. Every error names the file, and where
//! it can the line and the column or field, and says what was expected.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file something went wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    pub path: PathBuf,
    pub line: Option<u64>,
    /// A CSV column name or a JSON field path (`cameras[0].fx`).
    pub field: Option<String>,
}

impl Location {
    pub fn file(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            line: None,
            field: None,
        }
    }
    pub fn line(path: impl Into<PathBuf>, line: u64) -> Self {
        Self {
            path: path.into(),
            line: Some(line),
            field: None,
        }
    }
    pub fn field(path: impl Into<PathBuf>, line: Option<u64>, field: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            line,
            field: Some(field.into()),
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(field) = &self.field {
            write!(f, ": `{field}`")?;
        }
        Ok(())
    }
}

/// An error in a timtam input or output file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The OS error is part of the message, not a separate source: a chain printed
    /// in full (`{:#}`) says it once.
    #[error("{}: {error}", .path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{location}: {message}")]
    Invalid { location: Location, message: String },
}

impl FormatError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        FormatError::Io {
            path: path.to_path_buf(),
            error: source,
        }
    }
    pub fn invalid(location: Location, message: impl Into<String>) -> Self {
        FormatError::Invalid {
            location,
            message: message.into(),
        }
    }
    /// A JSON syntax or shape error, with the line serde found it on.
    pub fn json(path: &Path, e: serde_json::Error) -> Self {
        let line = (e.line() > 0).then_some(e.line() as u64);
        FormatError::invalid(
            Location {
                path: path.to_path_buf(),
                line,
                field: None,
            },
            e.to_string(),
        )
    }

    /// Parses JSON text into `T`, errors naming the file and line.
    pub fn parse_json<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
        serde_json::from_str(text).map_err(|e| Self::json(path, e))
    }

    /// The location the error names, if it is about content rather than I/O.
    pub fn location(&self) -> Option<&Location> {
        match self {
            FormatError::Invalid { location, .. } => Some(location),
            FormatError::Io { .. } => None,
        }
    }
}

/// A problem that did not stop the load: reported, never silently dropped.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Warning {
    pub location: String,
    pub message: String,
}

impl Warning {
    pub fn new(location: &Location, message: impl Into<String>) -> Self {
        Self {
            location: location.to_string(),
            message: message.into(),
        }
    }
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.location, self.message)
    }
}

pub type Result<T, E = FormatError> = std::result::Result<T, E>;
