//! Error types shared by every stage, and the exit-code policy of the CLI.
//!
//! Two families matter to users: *input* errors (a file, line or field that is not what
//! was expected; a plan the robot cannot execute) exit with code 2, and *runtime*
//! failures (I/O while writing, hardware faults) exit with code 1.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in an input a problem was found. Every part is optional because not every
/// input is a line-oriented file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Location {
    pub file: Option<PathBuf>,
    pub line: Option<u64>,
    pub column: Option<String>,
}

impl Location {
    pub fn file(path: &Path) -> Self {
        Location { file: Some(path.to_path_buf()), ..Default::default() }
    }

    pub fn at_line(mut self, line: u64) -> Self {
        self.line = Some(line);
        self
    }

    pub fn at_column(mut self, column: impl Into<String>) -> Self {
        self.column = Some(column.into());
        self
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if let Some(file) = &self.file {
            parts.push(file.display().to_string());
        }
        if let Some(line) = self.line {
            parts.push(format!("line {line}"));
        }
        if let Some(column) = &self.column {
            parts.push(format!("column {column}"));
        }
        write!(f, "{}", parts.join(", "))
    }
}

/// The crate's error type.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Malformed or inconsistent input; `location` says where.
    #[error("{location}: {message}")]
    Input { location: Location, message: String },

    /// Input that parses but asks for something impossible (e.g. unreachable plan points).
    #[error("{0}")]
    Rejected(String),

    /// I/O failure with the path it concerned.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error, input: bool },

    /// A failure while doing the work (not the user's input).
    #[error("{0}")]
    Runtime(String),
}

impl Error {
    pub fn input(location: Location, message: impl Into<String>) -> Self {
        Error::Input { location, message: message.into() }
    }

    /// An I/O error while reading an input file (exit code 2: the input is missing or unreadable).
    pub fn reading(path: &Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source, input: true }
    }

    /// An I/O error while writing an output (exit code 1).
    pub fn writing(path: &Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source, input: false }
    }

    /// Exit code policy: 2 for invalid input or usage, 1 for runtime failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input { .. } | Error::Rejected(_) => 2,
            Error::Io { input: true, .. } => 2,
            Error::Io { input: false, .. } | Error::Runtime(_) => 1,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Panics inside a guarded decoder call print nothing while this is above zero.
static QUIET_PANICS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Runs a third-party file decoder (Parquet, netCDF, HDF5) on `path`, turning a panic
/// inside it into an input error naming the file. Those decoders assert on some corrupt
/// inputs (a flipped bit in Parquet metadata or a page) rather than returning an error; a
/// corrupt file must still end in a located message and exit 2, not a crash. The panic
/// message is not printed while a guard is active (the error carries it instead).
pub fn guard_decoder<T>(path: &Path, what: &str, decode: impl FnOnce() -> Result<T>) -> Result<T> {
    use std::sync::atomic::Ordering;
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET_PANICS.load(Ordering::SeqCst) == 0 {
                previous(info);
            }
        }));
    });
    QUIET_PANICS.fetch_add(1, Ordering::SeqCst);
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode));
    QUIET_PANICS.fetch_sub(1, Ordering::SeqCst);
    outcome.unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        Err(Error::input(Location::file(path), format!("not a readable {what} file (its decoder failed: {message})")))
    })
}
