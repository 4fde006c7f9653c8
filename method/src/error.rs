//! Typed errors of the data layer.
//!
//! Every error names the file, and where it applies the record and the field, so a user with a
//! malformed dataset knows exactly what to fix. Nothing here panics on input.

use std::fmt;
use std::path::PathBuf;

/// Where in a file a problem is: the record (by id or index) and the field.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Location {
    /// The record: its id where it has one, else its index or key in the file.
    pub record: Option<String>,
    /// The field, as a dotted path (`timing.phrase_start`).
    pub field: Option<String>,
}

impl Location {
    /// A location that names only the record.
    pub fn record(record: impl Into<String>) -> Self {
        Self {
            record: Some(record.into()),
            field: None,
        }
    }

    /// A location that names the record and the field.
    pub fn field(record: impl Into<String>, field: impl Into<String>) -> Self {
        Self {
            record: Some(record.into()),
            field: Some(field.into()),
        }
    }
}

/// What was wrong.
#[derive(Debug, thiserror::Error)]
pub enum DataErrorKind {
    #[error("cannot read: {0}")]
    Io(#[source] std::io::Error),
    #[error("not valid UTF-8 at line {line} (byte {byte})")]
    NotUtf8 { line: usize, byte: usize },
    #[error("invalid JSON at line {line}, column {column}: {message}")]
    Json {
        line: usize,
        column: usize,
        message: String,
    },
    #[error("invalid TOML: {0}")]
    Toml(String),
    #[error("invalid CSV: {0}")]
    Csv(String),
    #[error("missing")]
    Missing,
    #[error("{0}")]
    Invalid(String),
    #[error("not a finite number ({0})")]
    NotFinite(f64),
    #[error("unknown object id {id:?} (not in scene {room})")]
    UnknownObject { id: String, room: String },
    #[error("duplicate id {0:?}")]
    DuplicateId(String),
    #[error("npy dtype is {found}, expected little-endian float32 ('<f4')")]
    NpyDtype { found: String },
    #[error("npy shape is {found:?}, expected (T, {joints}, 3)")]
    NpyShape { found: Vec<u64>, joints: usize },
    #[error("npy array is truncated: header promises {expected} bytes of data, file has {found}")]
    NpyTruncated { expected: u64, found: u64 },
    #[error("npy file has {0} bytes after the array")]
    NpyTrailing(u64),
    #[error("npy array is in Fortran order, expected C order")]
    NpyFortranOrder,
    #[error("not a valid npy file: {0}")]
    NpyHeader(String),
    #[error("non-finite value {value} at frame {frame}, joint {joint}, axis {axis}")]
    NonFiniteMotion {
        frame: usize,
        joint: usize,
        axis: usize,
        value: f32,
    },
}

/// An error in reading or validating a dataset file.
#[derive(Debug)]
pub struct DataError {
    pub path: PathBuf,
    pub location: Location,
    pub kind: DataErrorKind,
}

impl DataError {
    pub fn new(path: impl Into<PathBuf>, location: Location, kind: DataErrorKind) -> Self {
        Self {
            path: path.into(),
            location,
            kind,
        }
    }

    /// An error about the whole file.
    pub fn file(path: impl Into<PathBuf>, kind: DataErrorKind) -> Self {
        Self::new(path, Location::default(), kind)
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::file(path, DataErrorKind::Io(source))
    }

    /// A problem with one field of one record.
    pub fn field(
        path: impl Into<PathBuf>,
        record: impl Into<String>,
        field: impl Into<String>,
        kind: DataErrorKind,
    ) -> Self {
        Self::new(path, Location::field(record, field), kind)
    }
}

impl fmt::Display for DataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(record) = &self.location.record {
            write!(f, ": record {record}")?;
        }
        if let Some(field) = &self.location.field {
            write!(f, ": field `{field}`")?;
        }
        write!(f, ": {}", self.kind)
    }
}

impl std::error::Error for DataError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        std::error::Error::source(&self.kind)
    }
}

/// Reads a file as UTF-8 text, with an error that names the line of the first bad byte.
pub fn read_utf8(path: &std::path::Path) -> Result<String, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| {
        let byte = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..byte].iter().filter(|&&b| b == b'\n').count();
        DataError::file(path, DataErrorKind::NotUtf8 { line, byte })
    })
}

/// Turns a serde_json error into a located [`DataErrorKind::Json`].
pub fn json_kind(err: &serde_json::Error) -> DataErrorKind {
    DataErrorKind::Json {
        line: err.line(),
        column: err.column(),
        message: err.to_string(),
    }
}
