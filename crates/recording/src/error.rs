//! The one error type of the crate: every variant says what went wrong and where.

use std::fmt;
use std::path::PathBuf;

/// Everything that can go wrong reading, writing or checking a run.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// An operating-system error on a file.
    #[error("{}: {op}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What we were doing ("open", "write", "rename", ...).
        op: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A CSV problem at a known line and column (both 1-based).
    #[error("{}:{line}:{column}: {problem}", file.display())]
    Csv {
        /// The file (or `<memory>` for text parsed from a string).
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column (characters) of the offending field.
        column: usize,
        /// What is wrong.
        problem: CsvProblem,
    },
    /// The file is not MCAP at all (bad magic or header).
    #[error("{}: not an MCAP file: {detail}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        detail: String,
    },
    /// The MCAP library failed while writing.
    #[error("{}: MCAP write failed: {source}", path.display())]
    McapWrite {
        /// The file being written.
        path: PathBuf,
        /// The library error.
        #[source]
        source: ::mcap::McapError,
    },
    /// A message inside an MCAP file could not be decoded.
    #[error("{}: topic {topic} message #{index} (log time {log_time_ns} ns): {problem}", path.display())]
    Message {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// 0-based index of the message on its topic.
        index: usize,
        /// The message's log time.
        log_time_ns: u64,
        /// What is wrong.
        problem: String,
    },
    /// The file holds no wrench messages, so there is no run in it.
    #[error("{}: no messages on {topic}: not a contactd run", path.display())]
    NoWrench {
        /// The file.
        path: PathBuf,
        /// The topic we looked for.
        topic: &'static str,
    },
    /// A run that breaks one of the [`crate::Run`] invariants.
    #[error("run {name:?}: {problem}")]
    Invalid {
        /// The run's name.
        name: String,
        /// What is wrong (field, index, value).
        problem: String,
    },
    /// The file extension selects no format.
    #[error("{}: unsupported extension (expected .csv or .mcap)", path.display())]
    Extension {
        /// The file.
        path: PathBuf,
    },
    /// A folder given to [`crate::load_runs`] holds no run.
    #[error("{}: no .csv or .mcap runs found", path.display())]
    NoRuns {
        /// The folder.
        path: PathBuf,
    },
    /// A run-parameter JSON file that cannot be used as metadata.
    #[error("{}: metadata: {problem}", path.display())]
    Meta {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A misuse of the streaming writer (bad argument), with the argument and its value.
    #[error("{}: {problem}", path.display())]
    Writer {
        /// The file being written.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// `<path>.partial` already exists: another process is writing the same output (`live`),
    /// or an interrupted recording left it. Either way it is not overwritten: it may be the only
    /// copy of a session.
    #[error(
        "{}: {}",
        partial.display(),
        if *live {
            "another process is writing this output right now; choose another output path"
        } else {
            "left by an interrupted recording (it may hold data: recover it with `contactd export`), \
             so it is not overwritten; move or delete it, or choose another output path"
        }
    )]
    PartialExists {
        /// The temporary file that is in the way.
        partial: PathBuf,
        /// Whether a live writer holds its lock.
        live: bool,
    },
    /// A pre-processing step got arguments or data it cannot work on.
    #[error("preprocess {step}: {problem}")]
    Preprocess {
        /// The step (`tare`, `ema`, ...).
        step: &'static str,
        /// What is wrong.
        problem: String,
    },
}

impl RecordingError {
    pub(crate) fn io(path: impl Into<PathBuf>, op: &'static str, source: std::io::Error) -> Self {
        RecordingError::Io {
            path: path.into(),
            op,
            source,
        }
    }
}

/// What is wrong at a CSV position.
#[derive(Debug, Clone, PartialEq)]
pub enum CsvProblem {
    /// The file has no header line (only blank lines and comments, or nothing).
    Empty,
    /// The header names no column we need.
    MissingColumn {
        /// The column.
        name: &'static str,
    },
    /// A needed column appears twice in the header.
    DuplicateColumn {
        /// The column.
        name: String,
    },
    /// A header line but no data rows.
    NoRows,
    /// A data row with fewer fields than the header needs.
    TooFewFields {
        /// Fields the row must have to reach the last needed column.
        needed: usize,
        /// Fields it has.
        got: usize,
    },
    /// A field that does not parse as a number.
    BadNumber {
        /// The column name.
        column: String,
        /// The text found.
        text: String,
    },
    /// A time that is not finite.
    NonFiniteTime {
        /// The text found.
        text: String,
    },
    /// A time that is not strictly greater than the previous row's.
    NonMonotonicTime {
        /// The previous time.
        previous: f64,
        /// This row's time.
        got: f64,
    },
    /// A phase label that is not an integer in `1..=max`.
    BadPhase {
        /// The text found.
        text: String,
        /// The largest valid label (number of phase names).
        max: usize,
    },
    /// A quoted field without its closing quote.
    UnterminatedQuote,
}

impl fmt::Display for CsvProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CsvProblem::Empty => write!(f, "empty file: no header line"),
            CsvProblem::MissingColumn { name } => {
                write!(f, "header lacks the required column {name:?}")
            }
            CsvProblem::DuplicateColumn { name } => write!(f, "column {name:?} appears twice"),
            CsvProblem::NoRows => write!(f, "header only: no data rows"),
            CsvProblem::TooFewFields { needed, got } => {
                write!(f, "row has {got} fields, needs at least {needed}")
            }
            CsvProblem::BadNumber { column, text } => {
                write!(f, "column {column}: {text:?} is not a number")
            }
            CsvProblem::NonFiniteTime { text } => write!(f, "column t: {text:?} is not finite"),
            CsvProblem::NonMonotonicTime { previous, got } => write!(
                f,
                "column t: time {got} is not after the previous row's {previous}"
            ),
            CsvProblem::BadPhase { text, max } => {
                write!(f, "column phase: {text:?} is not an integer in 1..={max}")
            }
            CsvProblem::UnterminatedQuote => write!(f, "quoted field has no closing quote"),
        }
    }
}
