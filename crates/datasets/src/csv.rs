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
    /// A row with the same stamp as the previous one: dropped, with its location.
    Duplicate(DatasetError),
}

/// Streams an EuRoC `imu0/data.csv`: `timestamp [ns], w_x, w_y, w_z, a_x, a_y, a_z`.
pub(crate) struct ImuCsv {
    lines: Lines,
    last: Option<(i64, usize)>,
}

impl ImuCsv {
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        Ok(ImuCsv {
            lines: Lines::open(path)?,
            last: None,
        })
    }

    /// The next row; errors name the file and line. After an unsorted row the reader goes on
    /// (lint mode collects every problem), keeping the largest stamp seen as reference.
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
            if let Some((t_prev, l_prev)) = self.last {
                let hint = seconds_hint(s.t_ns);
                if s.t_ns == t_prev && !hint.is_empty() {
                    // stamps in seconds collide by the hundred: an error, not dropped rows
                    return Some(Err(DatasetError::line(
                        path,
                        no,
                        format!(
                            "duplicate IMU time stamp {} (as line {l_prev}){hint}",
                            s.t_ns
                        ),
                    )));
                }
                if s.t_ns == t_prev {
                    return Some(Ok(ImuItem::Duplicate(DatasetError::line(
                        path,
                        no,
                        format!("duplicate IMU time stamp {} (as line {l_prev})", s.t_ns),
                    ))));
                }
                if s.t_ns < t_prev {
                    return Some(Err(DatasetError::line(
                        path,
                        no,
                        format!(
                            "IMU time stamps not sorted: {} after {t_prev} (line {l_prev}){hint}",
                            s.t_ns
                        ),
                    )));
                }
            }
            self.last = Some((s.t_ns, no));
            return Some(Ok(ImuItem::Sample(s)));
        }
    }
}

fn parse_imu(line: &Line<'_>) -> Result<ImuSample, String> {
    let f: [&str; 7] = split_fields(line)?;
    let t_ns = parse_ns(f[0], "time stamp")?;
    const NAMES: [&str; 6] = ["w_x", "w_y", "w_z", "a_x", "a_y", "a_z"];
    let mut v = [0.0; 6];
    for k in 0..6 {
        v[k] = parse_f64(f[k + 1], NAMES[k])?;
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
            Ok(ImuItem::Duplicate(e)) => sink.fault(FaultKind::DuplicateImuStamp, e),
            Err(e) => {
                sink.error(e);
                if sink.stop() {
                    return None;
                }
            }
        }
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
/// Unsorted and duplicate stamps are errors: they would make frame order ambiguous.
pub(crate) fn scan_cam_index(path: &Path, image_dir: &Path, sink: &mut Sink) -> Vec<CamRow> {
    let mut rows: Vec<CamRow> = Vec::new();
    let end = scan_data_lines(path, sink, true, |line, sink| {
        let no = line.no;
        let parsed = split_fields::<2>(line)
            .and_then(|f| Ok((parse_ns(f[0], "time stamp")?, f[1].to_string())));
        match parsed {
            Ok((t, name)) if name.is_empty() => {
                let _ = t;
                sink.error(DatasetError::line(path, no, "empty image file name"));
            }
            Ok((t, name)) => {
                if let Some(prev) = rows.last() {
                    if t == prev.t_ns {
                        sink.error(DatasetError::line(
                            path,
                            no,
                            format!(
                                "duplicate frame time stamp {t} (as line {}){}",
                                prev.line,
                                seconds_hint(t)
                            ),
                        ));
                        return;
                    }
                    if t < prev.t_ns {
                        sink.error(DatasetError::line(
                            path,
                            no,
                            format!(
                                "frame time stamps not sorted: {t} after {} (line {}){}",
                                prev.t_ns,
                                prev.line,
                                seconds_hint(t)
                            ),
                        ));
                        return;
                    }
                }
                rows.push(CamRow {
                    t_ns: t,
                    file: image_dir.join(name),
                    line: no,
                });
            }
            Err(msg) => sink.error(DatasetError::line(path, no, msg)),
        }
    });
    if matches!(end, ScanEnd::Unopened | ScanEnd::Stopped) {
        return Vec::new();
    }
    if rows.is_empty() && sink.errors.is_empty() {
        sink.error(DatasetError::file(path, "no frames listed"));
    }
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
        assert_eq!(msgs.len(), 6, "{msgs:#?}");
        assert!(
            msgs[0].starts_with(&at(3)) && msgs[0].contains("w_x is not finite"),
            "{}",
            msgs[0]
        );
        assert!(
            msgs[1].starts_with(&at(4)) && msgs[1].contains("w_y is not finite"),
            "{}",
            msgs[1]
        );
        assert!(
            msgs[2].starts_with(&at(5)) && msgs[2].contains("w_z 'x' is not a number"),
            "{}",
            msgs[2]
        );
        assert!(
            msgs[3].starts_with(&at(8))
                && msgs[3].contains("not sorted: 1000000004500 after 1000000005000"),
            "{}",
            msgs[3]
        );
        assert!(
            msgs[4].starts_with(&at(9)) && msgs[4].contains("expected 7 fields, found 3"),
            "{}",
            msgs[4]
        );
        assert!(
            msgs[5].starts_with(&at(10)) && msgs[5].contains("truncated line: 4 of 7"),
            "{}",
            msgs[5]
        );
        // the duplicate stamp is recoverable: counted, row dropped
        assert_eq!(sink.faults.count(FaultKind::DuplicateImuStamp), 1);
        let dup = sink.faults.first()[0].error.to_string();
        assert!(
            dup.starts_with(&at(7))
                && dup.contains("duplicate IMU time stamp 1000000005000 (as line 6)"),
            "{dup}"
        );
        assert_eq!(s.unwrap().count, 2); // rows at 1000 and 5000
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
            "#timestamp [ns],filename\n10,a.png\n20,b.png\n20,c.png\n15,d.png\n30\n40,\n50,e.png\n",
        );
        let mut sink = Sink::new(false);
        let rows = scan_cam_index(&p, Path::new("/img"), &mut sink);
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert_eq!(
            rows.iter().map(|r| r.t_ns).collect::<Vec<_>>(),
            [10, 20, 50]
        );
        assert_eq!(rows[2].file, Path::new("/img/e.png"));
        assert_eq!(rows[2].line, 8);
        assert!(
            msgs[0].contains(":4: duplicate frame time stamp 20 (as line 3)"),
            "{msgs:?}"
        );
        assert!(
            msgs[1].contains(":5: frame time stamps not sorted: 15 after 20"),
            "{msgs:?}"
        );
        assert!(
            msgs[2].contains(":6: expected 2 fields, found 1"),
            "{msgs:?}"
        );
        assert!(msgs[3].contains(":7: empty image file name"), "{msgs:?}");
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
