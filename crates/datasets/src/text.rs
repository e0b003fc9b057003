//! Line-by-line text reading with line numbers, and exact number parsing for CSV fields.

use crate::error::{DatasetError, Sink};
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// Longest line accepted, bytes (without the line ending): a longer line (a binary file,
/// `/dev/zero`) is an error instead of an unbounded buffer.
pub(crate) const MAX_LINE_BYTES: usize = 65536;

/// Reads a text file one line at a time, keeping the 1-based line number; memory is one line.
pub(crate) struct Lines {
    path: PathBuf,
    reader: BufReader<File>,
    buf: Vec<u8>,
    line: usize,
    /// Set after a line longer than [`MAX_LINE_BYTES`]: the rest of the file is not read.
    stopped: bool,
}

/// One line: its number, its text without the line ending, and whether it had one.
pub(crate) struct Line<'a> {
    pub no: usize,
    pub text: &'a str,
    pub terminated: bool,
}

impl Lines {
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        if path.is_dir() {
            return Err(DatasetError::file(path, "is a directory, not a file"));
        }
        let f = File::open(path).map_err(|e| DatasetError::io(path, e))?;
        Ok(Lines {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(1 << 16, f),
            buf: Vec::with_capacity(256),
            line: 0,
            stopped: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The next line, `None` at the end of the file.
    pub fn next_line(&mut self) -> Option<Result<Line<'_>, DatasetError>> {
        if self.stopped {
            return None;
        }
        self.buf.clear();
        let mut limited = (&mut self.reader).take(MAX_LINE_BYTES as u64 + 1);
        match limited.read_until(b'\n', &mut self.buf) {
            Ok(0) => None,
            Ok(n) if n > MAX_LINE_BYTES && self.buf.last() != Some(&b'\n') => {
                self.line += 1;
                self.stopped = true;
                Some(Err(DatasetError::line(
                    &self.path,
                    self.line,
                    format!("line longer than {MAX_LINE_BYTES} bytes"),
                )))
            }
            Ok(_) => {
                self.line += 1;
                let mut end = self.buf.len();
                let terminated = self.buf[end - 1] == b'\n';
                if terminated {
                    end -= 1;
                }
                if end > 0 && self.buf[end - 1] == b'\r' {
                    end -= 1;
                }
                // A UTF-8 byte-order mark (editors on Windows write one) is not part of the data.
                let start = if self.line == 1 && self.buf[..end].starts_with(b"\xef\xbb\xbf") {
                    3
                } else {
                    0
                };
                match std::str::from_utf8(&self.buf[start..end]) {
                    Ok(text) => Some(Ok(Line {
                        no: self.line,
                        text,
                        terminated,
                    })),
                    Err(_) => Some(Err(DatasetError::line(
                        &self.path,
                        self.line,
                        "not valid UTF-8 text",
                    ))),
                }
            }
            Err(e) => Some(Err(DatasetError::io(&self.path, e))),
        }
    }
}

/// How a scan of data lines ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ScanEnd {
    /// Every line was read.
    Done,
    /// The file could not be opened (reported to the sink).
    Unopened,
    /// A line could not be read (reported); the lines before it were seen.
    ReadError,
    /// A strict scan stopped after the line that raised its first error.
    Stopped,
}

/// Calls `f` on every data line of `path` (blank lines and `#` comments skipped), reporting
/// open and read errors to `sink`. With `stop_when_strict`, a strict sink ends the scan at its
/// first error. The one loop behind every line-oriented index file of the readers.
pub(crate) fn scan_data_lines(
    path: &Path,
    sink: &mut Sink,
    stop_when_strict: bool,
    mut f: impl FnMut(&Line<'_>, &mut Sink),
) -> ScanEnd {
    let mut lines = match Lines::open(path) {
        Ok(l) => l,
        Err(e) => {
            sink.error(e);
            return ScanEnd::Unopened;
        }
    };
    while let Some(line) = lines.next_line() {
        let line = match line {
            Ok(l) => l,
            Err(e) => {
                sink.error(e);
                return ScanEnd::ReadError;
            }
        };
        if is_comment(line.text) {
            continue;
        }
        f(&line, sink);
        if stop_when_strict && sink.stop() {
            return ScanEnd::Stopped;
        }
    }
    ScanEnd::Done
}

/// Splits a CSV line into `N` trimmed fields. A line with fewer fields is reported as truncated
/// when it is the unterminated last line of the file, as malformed otherwise.
pub(crate) fn split_fields<'a, const N: usize>(line: &Line<'a>) -> Result<[&'a str; N], String> {
    let mut out = [""; N];
    let mut n = 0usize;
    for f in line.text.split(',').map(str::trim) {
        if n < N {
            out[n] = f;
        }
        n += 1;
    }
    if n == N {
        Ok(out)
    } else if n < N && !line.terminated {
        Err(format!(
            "truncated line: {n} of {N} fields (the file ends in the middle of a line)"
        ))
    } else {
        Err(format!("expected {N} fields, found {n}"))
    }
}

/// True for lines that carry no data: empty, or a `#` comment / header.
pub(crate) fn is_comment(text: &str) -> bool {
    let t = text.trim_start();
    t.is_empty() || t.starts_with('#')
}

/// Time stamps below this (1000 s, as nanoseconds) that collide were most likely written in
/// seconds (datasets start at a clock's epoch time, the simulator at 1000 s).
const SECONDS_LIKE_NS: i64 = 1_000_000_000_000;

/// What a time column in seconds is told.
pub(crate) const SECONDS_HINT: &str =
    "time stamps look like seconds; EuRoC csv files use integer nanoseconds";

/// The hint for a duplicated (or unsorted) stamp `t` that looks like seconds, else "".
pub(crate) fn seconds_hint(t: i64) -> String {
    if t.abs() < SECONDS_LIKE_NS {
        format!(": {SECONDS_HINT}")
    } else {
        String::new()
    }
}

/// An integer nanosecond time stamp (a decimal number is refused as seconds).
pub(crate) fn parse_ns(field: &str, what: &str) -> Result<i64, String> {
    let f = field.trim();
    if f.contains('.') && f.parse::<f64>().is_ok_and(f64::is_finite) {
        return Err(format!("{what} '{f}': {SECONDS_HINT}"));
    }
    if f.is_empty()
        || !f
            .bytes()
            .enumerate()
            .all(|(i, b)| b.is_ascii_digit() || (i == 0 && b == b'-'))
    {
        return Err(format!(
            "{what} '{f}' is not an integer nanosecond time stamp"
        ));
    }
    f.parse::<i64>()
        .map_err(|_| format!("{what} '{f}' is out of range"))
}

/// A finite floating-point value.
pub(crate) fn parse_f64(field: &str, what: &str) -> Result<f64, String> {
    let f = field.trim();
    match f.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{what} is not finite ('{f}')")),
        Err(_) => Err(format!("{what} '{f}' is not a number")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_longer_than_the_cap_is_an_error_naming_it_and_ends_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("data.csv");
        let mut text = b"1,2\n".to_vec();
        text.extend(std::iter::repeat_n(b'7', MAX_LINE_BYTES + 1));
        text.extend(b"\n3,4\n");
        std::fs::write(&p, &text).unwrap();
        let mut l = Lines::open(&p).unwrap();
        assert_eq!(l.next_line().unwrap().unwrap().text, "1,2");
        let e = l.next_line().unwrap().err().unwrap().to_string();
        assert!(
            e.ends_with("data.csv:2: line longer than 65536 bytes"),
            "{e}"
        );
        assert!(l.next_line().is_none());
        // exactly at the cap is fine
        let mut ok = vec![b'7'; MAX_LINE_BYTES];
        ok.push(b'\n');
        std::fs::write(&p, &ok).unwrap();
        let mut l = Lines::open(&p).unwrap();
        assert_eq!(l.next_line().unwrap().unwrap().text.len(), MAX_LINE_BYTES);
        assert!(l.next_line().is_none());
        // an endless file without line ends stops at the cap
        if Path::new("/dev/zero").exists() {
            let t0 = std::time::Instant::now();
            let mut l = Lines::open(Path::new("/dev/zero")).unwrap();
            let e = l.next_line().unwrap().err().unwrap().to_string();
            assert!(
                e.contains("/dev/zero:1: line longer than 65536 bytes"),
                "{e}"
            );
            assert!(l.next_line().is_none());
            assert!(t0.elapsed().as_secs() < 5);
        }
    }

    #[test]
    fn numbers_reject_non_finite_and_garbage() {
        assert_eq!(parse_f64(" 1.5 ", "x"), Ok(1.5));
        assert!(parse_f64("nan", "x").unwrap_err().contains("not finite"));
        assert!(parse_f64("inf", "x").unwrap_err().contains("not finite"));
        assert!(parse_f64("1.x", "x").unwrap_err().contains("not a number"));
        assert_eq!(
            parse_ns("1403715273262142976", "t"),
            Ok(1403715273262142976)
        );
        assert!(parse_ns("1.5", "t").is_err());
        assert!(
            parse_ns("99999999999999999999", "t")
                .unwrap_err()
                .contains("out of range")
        );
    }
}
