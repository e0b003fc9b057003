//! Errors and recoverable faults of the readers.
//!
//! A [`DatasetError`] always names where the problem is: a file and line, a file, or an MCAP
//! topic and message index. Recoverable problems (a duplicated IMU stamp, one unreadable image)
//! are [`Fault`]s: the reader skips the item, counts it in a [`FaultLog`] and goes on.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use trajectory::one_line;

/// A problem that makes a dataset (or one item of it) unusable.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file cannot be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A line of a text file is wrong.
    #[error("{}:{line}: {msg}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A file (or folder) as a whole is wrong: missing, wrong size, wrong layout.
    #[error("{}: {msg}", path.display())]
    File {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// An MCAP message cannot be used.
    #[error("{}: topic {topic}, message index {index}: {msg}", path.display())]
    Message {
        /// The MCAP file.
        path: PathBuf,
        /// The topic of the message.
        topic: String,
        /// 0-based index of the message within its channel.
        index: u64,
        /// What is wrong.
        msg: String,
    },
    /// A calibration file is wrong (the message names the file, line and field).
    #[error("calibration: {0}")]
    Calib(#[from] calib::CalibError),
    /// The image decoder thread ended without saying why (it panicked).
    #[error("the image decoder thread of {} stopped unexpectedly", path.display())]
    Worker {
        /// The dataset.
        path: PathBuf,
    },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn line(path: &Path, line: usize, msg: impl Into<String>) -> Self {
        DatasetError::Line {
            path: path.to_path_buf(),
            line,
            msg: one_line(msg.into()),
        }
    }

    pub(crate) fn file(path: &Path, msg: impl Into<String>) -> Self {
        DatasetError::File {
            path: path.to_path_buf(),
            msg: one_line(msg.into()),
        }
    }

    pub(crate) fn message(path: &Path, topic: &str, index: u64, msg: impl Into<String>) -> Self {
        DatasetError::Message {
            path: path.to_path_buf(),
            topic: one_line(topic.to_string()),
            index,
            msg: one_line(msg.into()),
        }
    }
}

/// Kinds of recoverable faults: the item is skipped, counted and the stream goes on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum FaultKind {
    /// An IMU row with the same time stamp as the previous one (the later row is dropped).
    DuplicateImuStamp,
    /// An image file that is missing or cannot be decoded (the frame is dropped).
    UnreadableImage,
    /// A camera frame without a partner in the other camera(s) (the frame is dropped).
    UnpairedFrame,
    /// A feature id observed twice in one camera frame (the second observation is dropped).
    DuplicateObservation,
    /// An MCAP message that cannot be decoded (it is dropped).
    UndecodableMessage,
    /// An MCAP message older than what was already emitted (beyond the reorder window; dropped).
    LateMessage,
    /// A csv row (IMU sample, camera frame) stamped earlier than the last one accepted, as after
    /// a clock jump backwards (dropped until the stamps pass the last accepted one again).
    TimeBackwards,
    /// An IMU row with a NaN or infinite value (dropped; the gap it leaves is handled as one).
    ImuNonfinite,
    /// A camera frame with the stamp of the previous one, or its rows repeated (dropped).
    DuplicateFrame,
    /// A camera frame identical to the previous one (same image bytes, or the same feature ids
    /// at the same pixels): a frozen camera repeating its last frame (dropped).
    FrozenFrame,
    /// Frames missing from a camera's stamps (a gap of more than 1.5 frame periods; counted
    /// per missing frame and camera).
    FrameGap,
}

impl FaultKind {
    /// A short human name.
    pub fn describe(self) -> &'static str {
        match self {
            FaultKind::DuplicateImuStamp => "duplicate IMU time stamps (row dropped)",
            FaultKind::UnreadableImage => "missing or unreadable images (frame dropped)",
            FaultKind::UnpairedFrame => "camera frames without a stereo partner (frame dropped)",
            FaultKind::DuplicateObservation => {
                "feature ids observed twice in one frame (observation dropped)"
            }
            FaultKind::UndecodableMessage => "undecodable MCAP messages (message dropped)",
            FaultKind::LateMessage => "MCAP messages out of time order (message dropped)",
            FaultKind::TimeBackwards => {
                "rows stamped earlier than the last accepted one (clock jump; row dropped)"
            }
            FaultKind::ImuNonfinite => "IMU rows with NaN or infinite values (row dropped)",
            FaultKind::DuplicateFrame => "duplicated camera frames (frame dropped)",
            FaultKind::FrozenFrame => "frozen camera: frames repeating the last one (dropped)",
            FaultKind::FrameGap => "camera frames missing from the stamps (per camera)",
        }
    }
}

impl fmt::Display for FaultKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.describe())
    }
}

/// One recoverable fault with its location.
#[derive(Debug)]
pub struct Fault {
    /// What kind of fault.
    pub kind: FaultKind,
    /// Where and what (file and line, or topic and message index).
    pub error: DatasetError,
}

/// Counts of recoverable faults and the first few of them with their locations.
///
/// Memory is bounded: only the first [`FaultLog::KEEP`] faults are kept in full.
#[derive(Debug, Default)]
pub struct FaultLog {
    counts: BTreeMap<FaultKind, u64>,
    first: Vec<Fault>,
}

impl FaultLog {
    /// How many faults are kept with their location.
    pub const KEEP: usize = 64;

    /// Records one fault.
    pub fn record(&mut self, kind: FaultKind, error: DatasetError) {
        *self.counts.entry(kind).or_insert(0) += 1;
        if self.first.len() < Self::KEEP {
            self.first.push(Fault { kind, error });
        }
    }

    /// Count per kind.
    pub fn counts(&self) -> &BTreeMap<FaultKind, u64> {
        &self.counts
    }

    /// Count of one kind.
    pub fn count(&self, kind: FaultKind) -> u64 {
        self.counts.get(&kind).copied().unwrap_or(0)
    }

    /// Total number of faults.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// The first faults, with locations.
    pub fn first(&self) -> &[Fault] {
        &self.first
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }
}

/// Collects the errors and faults of a scan. In strict mode (opening a dataset) the scan stops
/// at the first error; in lint mode (`rootvio info`) it collects them all (up to a bound).
#[derive(Debug)]
pub(crate) struct Sink {
    pub strict: bool,
    pub errors: Vec<DatasetError>,
    pub errors_omitted: usize,
    pub faults: FaultLog,
}

impl Sink {
    /// Most errors kept in lint mode; the rest are only counted.
    const MAX_ERRORS: usize = 1000;

    pub fn new(strict: bool) -> Self {
        Sink {
            strict,
            errors: Vec::new(),
            errors_omitted: 0,
            faults: FaultLog::default(),
        }
    }

    pub fn error(&mut self, e: DatasetError) {
        if self.errors.len() < Self::MAX_ERRORS {
            self.errors.push(e);
        } else {
            self.errors_omitted += 1;
        }
    }

    pub fn fault(&mut self, kind: FaultKind, e: DatasetError) {
        self.faults.record(kind, e);
    }

    /// True when a strict scan must stop.
    pub fn stop(&self) -> bool {
        self.strict && !self.errors.is_empty()
    }
}
