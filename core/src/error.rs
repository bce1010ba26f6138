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
    /// A field of a file; a name taken from the input (a CSV header) is quoted cut
    /// short, with its control characters escaped.
    pub fn field(path: impl Into<PathBuf>, line: Option<u64>, field: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            line,
            field: Some(shorten(&field.into(), 80)),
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
    /// An error in the content; the message, which may quote input, is kept to one
    /// line of at most 600 characters.
    pub fn invalid(location: Location, message: impl Into<String>) -> Self {
        FormatError::Invalid {
            location,
            message: shorten(&message.into(), 600),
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

    /// Parses JSON text into `T`, errors naming the file, the line and the field's path
    /// (`cameras[0].fx`). A byte-order mark is skipped, as the CSV reader does.
    pub fn parse_json<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut de = serde_json::Deserializer::from_str(text);
        let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            // A key of the file's own (a mutated one, say) can hold line breaks: the
            // message stays one line with them escaped.
            let field = escape_controls(&e.path().to_string());
            let inner = e.into_inner();
            let line = (inner.line() > 0).then_some(inner.line() as u64);
            // serde's message carries " at line L column C": the location says the line.
            let message = inner.to_string();
            let message = match message.rfind(" at line ") {
                Some(i) => message[..i].to_string(),
                None => message,
            };
            let message = escape_controls(&message);
            FormatError::invalid(
                Location {
                    path: path.to_path_buf(),
                    line,
                    field: (field != "." && !field.is_empty()).then_some(field),
                },
                shorten(&message, 200),
            )
        })?;
        // Trailing characters after the value.
        de.end().map_err(|e| Self::json(path, e))?;
        Ok(value)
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
        // One line, whatever input it quotes.
        write!(
            f,
            "{}: {}",
            shorten(&self.location, 300),
            shorten(&self.message, 600)
        )
    }
}

pub type Result<T, E = FormatError> = std::result::Result<T, E>;

/// `text` with its control characters (line breaks, tabs, ...) escaped as Rust writes
/// them, so that a message quoting user text stays on one line.
fn escape_controls(text: &str) -> String {
    if !text.chars().any(char::is_control) {
        return text.to_string();
    }
    text.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// `text` cut to `max` characters with an ellipsis, its control characters escaped
/// (`\n`), for messages that quote input: a message stays one short line.
pub fn shorten(text: &str, max: usize) -> String {
    let mut out = String::with_capacity(text.len().min(max + 8));
    for (count, c) in text.chars().enumerate() {
        if count == max {
            out.push('…');
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}
