//! The CSV files shared by the EuRoC/TUM-VI and stream formats: EuRoC IMU rows, ground-truth
//! rows, camera index rows. Each reader streams one line at a time and checks time order.

use crate::error::{DatasetError, FaultKind, Sink};
use crate::text::{
    Line, Lines, ScanEnd, is_comment, parse_f64, parse_ns, scan_data_lines, seconds_hint,
    split_fields,
};
use measurement::ImuSample;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// What an IMU row turned out to be.
pub(crate) enum ImuItem {
    /// A good sample.
    Sample(ImuSample),
    /// A row dropped as a recoverable fault (same stamp as the previous one, stamped before
    /// the last accepted one, a NaN value), with its location.
    Dropped(FaultKind, DatasetError),
}

/// Backward jumps (separate runs of rows older than the last accepted one) a file may hold and
/// still be read, dropping those rows: a clock jump or two is a fault, a shuffled file is an
/// error.
pub(crate) const MAX_BACKWARD_JUMPS: usize = 3;

/// The time order of a csv: the last accepted stamp and the backward jumps met.
#[derive(Debug, Default)]
pub(crate) struct Order {
    /// Stamp and line of the last accepted row.
    pub last: Option<(i64, usize)>,
    jumps: usize,
    in_jump: bool,
    accepted: usize,
    dropped: usize,
    /// Line and message of the first backward row.
    first: Option<(usize, String)>,
    /// When set, every accepted `(stamp, line)` is kept here (whole-file scans, for
    /// [`frame_gaps`]).
    pub accepted_rows: Option<Vec<(i64, usize)>>,
}

/// Where a stamp stands against the last accepted one.
pub(crate) enum Step {
    /// Later: accepted.
    Next,
    /// Equal, to the stamp of this line.
    Same(usize),
    /// Earlier than this stamp, of this line.
    Back(i64, usize),
}

impl Order {
    /// Checks stamp `t` of line `no`; only a later stamp becomes the new reference.
    pub fn check(&mut self, t: i64, no: usize) -> Step {
        match self.last {
            Some((tp, lp)) if t == tp => {
                self.in_jump = false;
                Step::Same(lp)
            }
            Some((tp, lp)) if t < tp => {
                if !self.in_jump {
                    self.jumps += 1;
                    self.in_jump = true;
                }
                self.dropped += 1;
                if self.first.is_none() {
                    self.first = Some((no, format!("{t} after {tp} (line {lp})")));
                }
                Step::Back(tp, lp)
            }
            _ => {
                self.in_jump = false;
                self.accepted += 1;
                self.last = Some((t, no));
                if let Some(v) = &mut self.accepted_rows {
                    v.push((t, no));
                }
                Step::Next
            }
        }
    }

    /// The error when the file is unsorted beyond clock jumps: more than
    /// [`MAX_BACKWARD_JUMPS`] backward jumps, or more rows dropped than kept.
    pub fn unsorted(&self, path: &Path, what: &str) -> Option<DatasetError> {
        let (no, first) = self.first.as_ref()?;
        (self.jumps > MAX_BACKWARD_JUMPS || self.dropped > self.accepted).then(|| {
            DatasetError::line(
                path,
                *no,
                format!(
                    "{what} time stamps not sorted: {first}; {} backward jumps dropping {} of {} \
                     rows (up to {MAX_BACKWARD_JUMPS} jumps dropping at most half the rows are \
                     read as clock jumps)",
                    self.jumps,
                    self.dropped,
                    self.dropped + self.accepted
                ),
            )
        })
    }
}

/// Streams an EuRoC `imu0/data.csv`: `timestamp [ns], w_x, w_y, w_z, a_x, a_y, a_z`.
pub(crate) struct ImuCsv {
    lines: Lines,
    pub order: Order,
}

impl ImuCsv {
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        Ok(ImuCsv {
            lines: Lines::open(path)?,
            order: Order::default(),
        })
    }

    /// The next row; errors name the file and line. Rows with a non-finite value, a repeated
    /// stamp or a stamp before the last accepted one are dropped as faults (see
    /// [`Order::unsorted`] for when the order is an error; the whole-file scan decides).
    pub fn next_item(&mut self) -> Option<Result<ImuItem, DatasetError>> {
        loop {
            let line = match self.lines.next_line()? {
                Ok(l) => l,
                Err(e) => return Some(Err(e)),
            };
            if is_comment(line.text) {
                continue;
            }
            let no = line.no;
            let parsed = parse_imu(&line);
            let path = self.lines.path();
            let s = match parsed {
                Ok(s) => s,
                Err(msg) => return Some(Err(DatasetError::line(path, no, msg))),
            };
            let values = s.gyro.iter().chain(s.accel.iter());
            if let Some(k) = values.clone().position(|v| !v.is_finite()) {
                const NAMES: [&str; 6] = ["w_x", "w_y", "w_z", "a_x", "a_y", "a_z"];
                let bad = values.clone().nth(k).copied().unwrap_or(f64::NAN);
                let e = DatasetError::line(
                    path,
                    no,
                    format!(
                        "{} is not finite ({bad}) at IMU time stamp {}: row dropped",
                        NAMES[k], s.t_ns
                    ),
                );
                return Some(Ok(ImuItem::Dropped(FaultKind::ImuNonfinite, e)));
            }
            let step = self.order.check(s.t_ns, no);
            if let Step::Same(lp) = step {
                let hint = seconds_hint(s.t_ns);
                if !hint.is_empty() {
                    // stamps in seconds collide by the hundred: an error, not dropped rows
                    return Some(Err(DatasetError::line(
                        path,
                        no,
                        format!("duplicate IMU time stamp {} (as line {lp}){hint}", s.t_ns),
                    )));
                }
            }
            return Some(Ok(match step {
                Step::Next => ImuItem::Sample(s),
                Step::Same(lp) => ImuItem::Dropped(
                    FaultKind::DuplicateImuStamp,
                    DatasetError::line(
                        path,
                        no,
                        format!("duplicate IMU time stamp {} (as line {lp})", s.t_ns),
                    ),
                ),
                Step::Back(tp, lp) => ImuItem::Dropped(
                    FaultKind::TimeBackwards,
                    DatasetError::line(
                        path,
                        no,
                        format!(
                            "IMU time stamp {} before {tp} (line {lp}): row dropped",
                            s.t_ns
                        ),
                    ),
                ),
            }));
        }
    }
}

/// Gaps in a camera's frame stamps (`(stamp, line)`, in order): an interval longer than 1.5
/// median intervals is a [`FaultKind::FrameGap`] for every frame missing in it.
pub(crate) fn frame_gaps(path: &Path, frames: &[(i64, usize)], sink: &mut Sink) {
    if frames.len() < 3 {
        return;
    }
    let mut d: Vec<i64> = frames.windows(2).map(|w| w[1].0 - w[0].0).collect();
    d.sort_unstable();
    let med = d[d.len() / 2];
    if med <= 0 {
        return;
    }
    for w in frames.windows(2) {
        let dt = w[1].0 - w[0].0;
        if dt.saturating_mul(2) > med.saturating_mul(3) {
            let missing = ((dt as f64 / med as f64).round() as u64)
                .saturating_sub(1)
                .max(1);
            for _ in 0..missing {
                sink.fault(
                    FaultKind::FrameGap,
                    DatasetError::line(
                        path,
                        w[1].1,
                        format!(
                            "{missing} frame(s) missing before this one: {:.3} s after the \
                             previous frame, {:.3} s is usual",
                            dt as f64 * 1e-9,
                            med as f64 * 1e-9
                        ),
                    ),
                );
            }
        }
    }
}

/// A number as written, NaN and infinities included (the IMU reader drops those rows).
fn parse_any_f64(field: &str, what: &str) -> Result<f64, String> {
    let f = field.trim();
    f.parse::<f64>()
        .map_err(|_| format!("{what} '{f}' is not a number"))
}

fn parse_imu(line: &Line<'_>) -> Result<ImuSample, String> {
    let f: [&str; 7] = split_fields(line)?;
    let t_ns = parse_ns(f[0], "time stamp")?;
    const NAMES: [&str; 6] = ["w_x", "w_y", "w_z", "a_x", "a_y", "a_z"];
    let mut v = [0.0; 6];
    for k in 0..6 {
        v[k] = parse_any_f64(f[k + 1], NAMES[k])?;
    }
    Ok(ImuSample {
        t_ns,
        gyro: Vector3::new(v[0], v[1], v[2]),
        accel: Vector3::new(v[3], v[4], v[5]),
    })
}

/// Count and time span of a time-stamped file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Span {
    /// Number of rows (or frames, or messages).
    pub count: usize,
    /// First time stamp, ns.
    pub first_ns: i64,
    /// Last time stamp, ns.
    pub last_ns: i64,
}

impl Span {
    pub(crate) fn push(&mut self, t: i64) {
        if self.count == 0 {
            self.first_ns = t;
        }
        self.last_ns = t;
        self.count += 1;
    }

    /// Mean rate over the span, Hz (`None` with fewer than two rows).
    pub fn rate_hz(&self) -> Option<f64> {
        (self.count > 1 && self.last_ns > self.first_ns)
            .then(|| (self.count - 1) as f64 * 1e9 / (self.last_ns - self.first_ns) as f64)
    }

    /// Duration first to last, seconds.
    pub fn duration_s(&self) -> f64 {
        (self.last_ns - self.first_ns) as f64 * 1e-9
    }
}

/// Reads a whole IMU csv to check it: every line parsed, order, duplicates (faults).
pub(crate) fn scan_imu(path: &Path, sink: &mut Sink) -> Option<Span> {
    let mut r = match ImuCsv::open(path) {
        Ok(r) => r,
        Err(e) => {
            sink.error(e);
            return None;
        }
    };
    let mut span = Span::default();
    while let Some(item) = r.next_item() {
        match item {
            Ok(ImuItem::Sample(s)) => span.push(s.t_ns),
            // the stream meets these rows again and counts them there
            Ok(ImuItem::Dropped(kind, e)) if !sink.strict => sink.fault(kind, e),
            Ok(ImuItem::Dropped(..)) => {}
            Err(e) => {
                sink.error(e);
                if sink.stop() {
                    return None;
                }
            }
        }
    }
    if let Some(e) = r.order.unsorted(path, "IMU") {
        sink.error(e);
        return None;
    }
    if span.count == 0 {
        sink.error(DatasetError::file(path, "no IMU rows"));
        return None;
    }
    Some(span)
}

/// One row of a camera index (`camN/data.csv`): time stamp, image file, line.
#[derive(Clone, Debug)]
pub(crate) struct CamRow {
    pub t_ns: i64,
    pub file: PathBuf,
    pub line: usize,
}

/// Reads `camN/data.csv` (`timestamp [ns],filename`), image paths relative to `image_dir`.
/// A repeated stamp ([`FaultKind::DuplicateFrame`]) and a stamp before the last accepted one
/// ([`FaultKind::TimeBackwards`], a clock jump) drop their row; a file unsorted beyond clock
/// jumps ([`Order::unsorted`]) is an error. Gaps in the stamps are counted
/// ([`frame_gaps`]).
pub(crate) fn scan_cam_index(path: &Path, image_dir: &Path, sink: &mut Sink) -> Vec<CamRow> {
    let mut rows: Vec<CamRow> = Vec::new();
    let mut order = Order::default();
    let end = scan_data_lines(path, sink, true, |line, sink| {
        let no = line.no;
        let parsed = split_fields::<2>(line)
            .and_then(|f| Ok((parse_ns(f[0], "time stamp")?, f[1].to_string())));
        match parsed {
            Ok((t, name)) if name.is_empty() => {
                let _ = t;
                sink.error(DatasetError::line(path, no, "empty image file name"));
            }
            Ok((t, name)) => match order.check(t, no) {
                Step::Next => rows.push(CamRow {
                    t_ns: t,
                    file: image_dir.join(name),
                    line: no,
                }),
                Step::Same(lp) if !seconds_hint(t).is_empty() => sink.error(DatasetError::line(
                    path,
                    no,
                    format!(
                        "duplicate frame time stamp {t} (as line {lp}){}",
                        seconds_hint(t)
                    ),
                )),
                Step::Same(lp) => sink.fault(
                    FaultKind::DuplicateFrame,
                    DatasetError::line(
                        path,
                        no,
                        format!("duplicate frame time stamp {t} (as line {lp}): row dropped"),
                    ),
                ),
                Step::Back(tp, lp) => sink.fault(
                    FaultKind::TimeBackwards,
                    DatasetError::line(
                        path,
                        no,
                        format!("frame time stamp {t} before {tp} (line {lp}): row dropped"),
                    ),
                ),
            },
            Err(msg) => sink.error(DatasetError::line(path, no, msg)),
        }
    });
    if matches!(end, ScanEnd::Unopened | ScanEnd::Stopped) {
        return Vec::new();
    }
    if let Some(e) = order.unsorted(path, "frame") {
        sink.error(e);
        if sink.strict {
            return Vec::new();
        }
    }
    if rows.is_empty() && sink.errors.is_empty() {
        sink.error(DatasetError::file(path, "no frames listed"));
    }
    let stamps: Vec<(i64, usize)> = rows.iter().map(|r| (r.t_ns, r.line)).collect();
    frame_gaps(path, &stamps, sink);
    rows
}

/// Checks a ground-truth csv: integer stamps, sorted and unique, `fields` finite numbers per
/// row (one of the accepted column counts).
pub(crate) fn scan_numeric_rows(path: &Path, accepted: &[usize], sink: &mut Sink) -> Option<Span> {
    let mut span = Span::default();
    let mut last_line = 0usize;
    let end = scan_data_lines(path, sink, true, |line, sink| {
        let no = line.no;
        match check_numeric_row(line, accepted) {
            Ok(t) => {
                if span.count > 0 && t <= span.last_ns {
                    let what = if t == span.last_ns {
                        "duplicate"
                    } else {
                        "unsorted"
                    };
                    sink.error(DatasetError::line(
                        path,
                        no,
                        format!(
                            "{what} time stamp {t} (line {last_line} has {}){}",
                            span.last_ns,
                            seconds_hint(t)
                        ),
                    ));
                } else {
                    span.push(t);
                    last_line = no;
                }
            }
            Err(msg) => sink.error(DatasetError::line(path, no, msg)),
        }
    });
    if end != ScanEnd::Done {
        return None;
    }
    if span.count == 0 {
        sink.error(DatasetError::file(path, "no data rows"));
        return None;
    }
    Some(span)
}

fn check_numeric_row(line: &Line<'_>, accepted: &[usize]) -> Result<i64, String> {
    let fields: Vec<&str> = line.text.split(',').map(str::trim).collect();
    if !accepted.contains(&fields.len()) {
        let want = accepted
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" or ");
        return Err(if !line.terminated && fields.len() < accepted[0] {
            format!(
                "truncated line: {} of {want} fields (the file ends in the middle of a line)",
                fields.len()
            )
        } else {
            format!("expected {want} fields, found {}", fields.len())
        });
    }
    let t = parse_ns(fields[0], "time stamp")?;
    for (k, f) in fields.iter().enumerate().skip(1) {
        parse_f64(f, &format!("field {}", k + 1))?;
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const HDR: &str = "#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n";

    fn lint_imu(text: &str) -> (Option<Span>, Sink, PathBuf, tempfile::TempDir) {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), "imu.csv", text);
        let mut sink = Sink::new(false);
        let s = scan_imu(&p, &mut sink);
        (s, sink, p, d)
    }

    #[test]
    fn imu_rows_parse_and_span() {
        let (s, sink, _, _d) = lint_imu(&format!(
            "{HDR}1000,0.1,0.2,0.3,1,2,9.8\r\n2000,0,0,0,0,0,9.8\n\n3000,0,0,0,0,0,9.8\n"
        ));
        assert!(sink.errors.is_empty() && sink.faults.is_empty());
        let s = s.unwrap();
        assert_eq!((s.count, s.first_ns, s.last_ns), (3, 1000, 3000));
        assert_eq!(s.rate_hz(), Some(1e6));
    }

    #[test]
    fn imu_bom_header_is_a_header() {
        let (s, sink, _, _d) = lint_imu(&format!(
            "\u{feff}{HDR}1000,0,0,0,0,0,9.8\r\n2000,0,0,0,0,0,9.8"
        ));
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert!(msgs.is_empty() && sink.faults.is_empty(), "{msgs:#?}");
        let s = s.unwrap();
        assert_eq!((s.count, s.first_ns, s.last_ns), (2, 1000, 2000));
    }

    #[test]
    fn imu_bad_rows_name_file_and_line() {
        let text = format!(
            "{HDR}1000000001000,0,0,0,0,0,9.8\n1000000002000,nan,0,0,0,0,9.8\n1000000003000,0,inf,0,0,0,9.8\n\
             1000000004000,0,0,x,0,0,9.8\n1000000005000,0,0,0,0,0,9.8\n1000000005000,1,0,0,0,0,9.8\n\
             1000000004500,0,0,0,0,0,9.8\n1000000006000,0,0\n1000000007000,0,0,0"
        );
        let (s, sink, p, _d) = lint_imu(&text);
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        let at = |l: usize| format!("{}:{l}: ", p.display());
        assert_eq!(msgs.len(), 3, "{msgs:#?}");
        assert!(
            msgs[0].starts_with(&at(5)) && msgs[0].contains("w_z 'x' is not a number"),
            "{}",
            msgs[0]
        );
        assert!(
            msgs[1].starts_with(&at(9)) && msgs[1].contains("expected 7 fields, found 3"),
            "{}",
            msgs[1]
        );
        assert!(
            msgs[2].starts_with(&at(10)) && msgs[2].contains("truncated line: 4 of 7"),
            "{}",
            msgs[2]
        );
        // recoverable, counted, the row dropped: NaN and infinite values, the duplicate
        // stamp, the stamp before the last accepted one (a clock jump back)
        let f = &sink.faults;
        assert_eq!(f.count(FaultKind::ImuNonfinite), 2);
        assert_eq!(f.count(FaultKind::DuplicateImuStamp), 1);
        assert_eq!(f.count(FaultKind::TimeBackwards), 1);
        let first: Vec<String> = f.first().iter().map(|x| x.error.to_string()).collect();
        assert!(
            first[0].starts_with(&at(3)) && first[0].contains("w_x is not finite (NaN)"),
            "{first:?}"
        );
        assert!(first[1].starts_with(&at(4)) && first[1].contains("w_y is not finite (inf)"));
        assert!(
            first[2].starts_with(&at(7))
                && first[2].contains("duplicate IMU time stamp 1000000005000 (as line 6)"),
            "{first:?}"
        );
        assert!(
            first[3].starts_with(&at(8))
                && first[3].contains("1000000004500 before 1000000005000 (line 6)"),
            "{first:?}"
        );
        assert_eq!(s.unwrap().count, 2); // rows at …1000 and …5000
    }

    #[test]
    fn imu_unsorted_beyond_clock_jumps_is_an_error() {
        // four separate backward jumps: more than MAX_BACKWARD_JUMPS
        let rows: String = [10, 20, 15, 30, 25, 40, 35, 50, 45, 60]
            .iter()
            .map(|t| format!("{t},0,0,0,0,0,9.8\n"))
            .collect();
        let (s, sink, p, _d) = lint_imu(&format!("{HDR}{rows}"));
        assert!(s.is_none());
        let e = sink.errors[0].to_string();
        assert!(
            e.starts_with(&format!("{}:4: ", p.display()))
                && e.contains("IMU time stamps not sorted: 15 after 20 (line 3); 4 backward jumps"),
            "{e}"
        );
        // one jump dropping most rows: an error too (a reversed file)
        let rows: String = (0..10)
            .rev()
            .map(|t| format!("{t},0,0,0,0,0,9.8\n"))
            .collect();
        let (_, sink, _, _d) = lint_imu(&format!("{HDR}{rows}"));
        assert!(sink.errors[0].to_string().contains("not sorted"));
    }

    #[test]
    fn imu_strict_stops_at_first_error() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            "imu.csv",
            &format!("{HDR}1,0,0,0,0,0,0\n2,0,0\n3,0,0\n"),
        );
        let mut sink = Sink::new(true);
        assert!(scan_imu(&p, &mut sink).is_none());
        assert_eq!(sink.errors.len(), 1);
        let mut sink = Sink::new(true);
        let e = scan_imu(&d.path().join("nope.csv"), &mut sink);
        assert!(e.is_none() && sink.errors[0].to_string().contains("nope.csv"));
        let p = write(d.path(), "empty.csv", HDR);
        let mut sink = Sink::new(false);
        scan_imu(&p, &mut sink);
        assert!(
            sink.errors[0]
                .to_string()
                .ends_with("empty.csv: no IMU rows")
        );
    }

    #[test]
    fn camera_index_order_and_duplicates() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            "data.csv",
            "#timestamp [ns],filename\n1000000000010,a.png\n1000000000020,b.png\n1000000000020,c.png\n\
             1000000000015,d.png\n1000000000030\n1000000000040,\n1000000000050,e.png\n",
        );
        let mut sink = Sink::new(false);
        let rows = scan_cam_index(&p, Path::new("/img"), &mut sink);
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert_eq!(
            rows.iter().map(|r| r.t_ns).collect::<Vec<_>>(),
            [1000000000010, 1000000000020, 1000000000050]
        );
        assert_eq!(rows[2].file, Path::new("/img/e.png"));
        assert_eq!(rows[2].line, 8);
        assert!(
            msgs[0].contains(":6: expected 2 fields, found 1"),
            "{msgs:?}"
        );
        assert!(msgs[1].contains(":7: empty image file name"), "{msgs:?}");
        assert_eq!(msgs.len(), 2, "{msgs:?}");
        // a repeated stamp and an isolated step back: the row dropped, counted
        let f: Vec<String> = sink
            .faults
            .first()
            .iter()
            .map(|x| x.error.to_string())
            .collect();
        assert_eq!(sink.faults.count(FaultKind::DuplicateFrame), 1);
        assert_eq!(sink.faults.count(FaultKind::TimeBackwards), 1);
        assert!(
            f[0].contains(":4: duplicate frame time stamp 1000000000020 (as line 3)"),
            "{f:?}"
        );
        assert!(
            f[1].contains(":5: frame time stamp 1000000000015 before 1000000000020 (line 3)"),
            "{f:?}"
        );
    }

    #[test]
    fn camera_index_gaps_are_counted_per_missing_frame() {
        let d = tempfile::tempdir().unwrap();
        let rows: String = [0, 50, 100, 250, 300, 350, 400]
            .iter()
            .map(|t| format!("{t},{t}.png\n"))
            .collect();
        let p = write(d.path(), "data.csv", &format!("#t,f\n{rows}"));
        let mut sink = Sink::new(true);
        let rows = scan_cam_index(&p, Path::new("/img"), &mut sink);
        assert_eq!(rows.len(), 7);
        assert!(sink.errors.is_empty());
        assert_eq!(sink.faults.count(FaultKind::FrameGap), 2);
        let e = sink.faults.first()[0].error.to_string();
        assert!(e.contains(":5: 2 frame(s) missing before this one"), "{e}");
    }

    #[test]
    fn ground_truth_rows_checked() {
        let d = tempfile::tempdir().unwrap();
        let row = |t: i64| format!("{t},0,0,0,1,0,0,0\n");
        let p = write(
            d.path(),
            "gt.csv",
            &format!(
                "#t,...\n{}{}{}1,2,3\n{}",
                row(1),
                row(2),
                row(2),
                "3,0,0,0,1,0,0,nan\n"
            ),
        );
        let mut sink = Sink::new(false);
        let s = scan_numeric_rows(&p, &[17, 8], &mut sink).unwrap();
        assert_eq!(s.count, 2);
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert!(
            msgs[0].contains(":4: duplicate time stamp 2 (line 3 has 2)"),
            "{msgs:?}"
        );
        assert!(
            msgs[1].contains(":5: expected 17 or 8 fields, found 3"),
            "{msgs:?}"
        );
        assert!(msgs[2].contains(":6: field 8 is not finite"), "{msgs:?}");
    }

    #[test]
    fn a_control_character_in_a_field_stays_one_line_in_the_message() {
        // found by the mutation tests: a lone `\r` inside a field was echoed raw
        let (_, sink, p, _d) = lint_imu(&format!(
            "{HDR}10\r00,0,0,0,0,0,9.8\n2000,0,0,0\x01,0,0,9.8\n"
        ));
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert_eq!(msgs.len(), 3, "{msgs:?}"); // and "no IMU rows"
        assert_eq!(
            msgs[0],
            format!(
                "{}:2: time stamp '10\\r00' is not an integer nanosecond time stamp",
                p.display()
            )
        );
        assert!(
            msgs[1].contains(":3: w_z '0\\u{1}' is not a number"),
            "{msgs:?}"
        );
        assert!(msgs.iter().all(|m| !m.chars().any(char::is_control)));
    }
}
