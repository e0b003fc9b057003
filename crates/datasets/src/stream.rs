//! Measurement streams (`../shared/data/streams/` layout): `imu0/data.csv` (EuRoC IMU),
//! `camN/features.csv` (`timestamp,feature_id,u,v`, rows grouped by frame in time order),
//! optional ground truth, Kalibr YAML. Yields `Measurement::Features` merged with the IMU.

use crate::csv::{ImuCsv, ImuItem, Order, Span, Step, frame_gaps};
use crate::error::{DatasetError, FaultKind, FaultLog, Sink};
use crate::text::{Lines, is_comment, parse_f64, parse_ns, split_fields};
use crate::worker::lock;
use measurement::{FeatureFrame, FeatureObs, Measurement};
use std::collections::{HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Header of `camN/features.csv` (written by [`StreamWriter`], skipped by [`FeatureCsv`]).
pub const FEATURES_HEADER: &str = "timestamp,feature_id,u,v";
/// Header of `landmarks.csv` (the simulator's true landmark positions, world frame).
pub const LANDMARKS_HEADER: &str = "feature_id,x,y,z";

/// Writes a stream's feature files, `camN/features.csv` (one row per observation, frames in
/// time order, u and v to 1/1000 px) and `landmarks.csv`, in the layout [`FeatureCsv`] reads:
/// the format's writer beside its reader. The IMU and ground truth are EuRoC csv files,
/// written by `trajectory`.
pub struct StreamWriter {
    cams: Vec<(std::io::BufWriter<std::fs::File>, PathBuf)>,
    root: PathBuf,
}

impl StreamWriter {
    /// Creates `root/<label>/features.csv` for each camera label (folders included).
    pub fn create(root: &Path, labels: &[&str]) -> Result<Self, DatasetError> {
        use std::io::Write;
        let cams = labels
            .iter()
            .map(|l| {
                let dir = root.join(l);
                std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
                let p = dir.join("features.csv");
                let f = std::fs::File::create(&p).map_err(|e| DatasetError::io(&p, e))?;
                let mut w = std::io::BufWriter::new(f);
                writeln!(w, "{FEATURES_HEADER}").map_err(|e| DatasetError::io(&p, e))?;
                Ok((w, p))
            })
            .collect::<Result<Vec<_>, DatasetError>>()?;
        Ok(Self {
            cams,
            root: root.to_path_buf(),
        })
    }

    /// Appends one frame (`f.cams[k]` to camera `k`); returns the observations written.
    pub fn write_frame(&mut self, f: &FeatureFrame) -> Result<usize, DatasetError> {
        use std::io::Write;
        let mut n = 0;
        for (obs, (w, p)) in f.cams.iter().zip(self.cams.iter_mut()) {
            for o in obs {
                writeln!(w, "{},{},{:.3},{:.3}", f.t_ns, o.id, o.uv[0], o.uv[1])
                    .map_err(|e| DatasetError::io(p, e))?;
            }
            n += obs.len();
        }
        Ok(n)
    }

    /// Flushes the feature files and writes `landmarks.csv` (id = index, metres, 1 µm).
    pub fn finish(mut self, landmarks: &[[f64; 3]]) -> Result<(), DatasetError> {
        use std::io::Write;
        for (w, p) in &mut self.cams {
            w.flush().map_err(|e| DatasetError::io(p, e))?;
        }
        let lp = self.root.join("landmarks.csv");
        let io = |e| DatasetError::io(&lp, e);
        let f = std::fs::File::create(&lp).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        writeln!(w, "{LANDMARKS_HEADER}").map_err(io)?;
        for (id, p) in landmarks.iter().enumerate() {
            writeln!(w, "{id},{:.6},{:.6},{:.6}", p[0], p[1], p[2]).map_err(io)?;
        }
        w.flush().map_err(io)
    }
}

/// A frame as read: stamp, observations, first line.
type RawFrame = (i64, Vec<FeatureObs>, usize);

/// A frame repeating the last one exactly is taken for a frozen camera from this many
/// observations on (a frame of one or two features may repeat when nothing moves).
const FROZEN_MIN_OBS: usize = 5;

/// Streams one camera's `features.csv`, one frame (group of rows with one stamp) at a time.
pub(crate) struct FeatureCsv {
    lines: Lines,
    pending: Option<(i64, FeatureObs, usize)>,
    /// Stamp and first line of the last frame emitted, and the backward jumps met.
    pub order: Order,
    /// The observations of the last frame emitted (a frozen camera repeats them).
    prev: Vec<FeatureObs>,
    seen: HashSet<u64>,
    /// Bad rows met inside a frame: the frame goes on, the errors come next.
    deferred: VecDeque<DatasetError>,
    eof: bool,
}

impl FeatureCsv {
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        Ok(FeatureCsv {
            lines: Lines::open(path)?,
            pending: None,
            order: Order::default(),
            prev: Vec::new(),
            seen: HashSet::new(),
            deferred: VecDeque::new(),
            eof: false,
        })
    }

    fn next_row(&mut self) -> Option<Result<(i64, FeatureObs, usize), DatasetError>> {
        loop {
            let line = match self.lines.next_line()? {
                Ok(l) => l,
                Err(e) => return Some(Err(e)),
            };
            // the header line `timestamp,feature_id,u,v`
            if is_comment(line.text) || line.text.starts_with("timestamp") {
                continue;
            }
            let no = line.no;
            let parsed = split_fields::<4>(&line).and_then(|f| {
                let t = parse_ns(f[0], "time stamp")?;
                let id = f[1]
                    .parse::<u64>()
                    .map_err(|_| format!("feature_id '{}' is not a non-negative integer", f[1]))?;
                let u = parse_f64(f[2], "u")?;
                let v = parse_f64(f[3], "v")?;
                Ok((t, FeatureObs { id, uv: [u, v] }))
            });
            return Some(match parsed {
                Ok((t, o)) => Ok((t, o, no)),
                Err(msg) => Err(DatasetError::line(self.lines.path(), no, msg)),
            });
        }
    }

    /// The next frame: stamp and observations. Recoverable faults go to `fault` and drop what
    /// they concern: a feature id repeated within a frame ([`FaultKind::DuplicateObservation`];
    /// every row of the frame repeated is one [`FaultKind::DuplicateFrame`]), a frame with the
    /// stamp of the last one ([`FaultKind::DuplicateFrame`]) or before it
    /// ([`FaultKind::TimeBackwards`]), a frame with exactly the ids and pixels of the last one
    /// ([`FaultKind::FrozenFrame`]).
    pub fn next_frame(
        &mut self,
        fault: &mut dyn FnMut(FaultKind, DatasetError),
    ) -> Option<Result<(i64, Vec<FeatureObs>), DatasetError>> {
        loop {
            let mut dups = Vec::new();
            let (t, obs, line) = match self.read_frame(&mut dups)? {
                Ok(f) => f,
                Err(e) => return Some(Err(e)),
            };
            let path = self.lines.path();
            if !dups.is_empty() && dups.len() == obs.len() {
                fault(
                    FaultKind::DuplicateFrame,
                    DatasetError::line(
                        path,
                        line,
                        format!("every row of frame {t} is listed twice: the copy dropped"),
                    ),
                );
            } else {
                for e in dups {
                    fault(FaultKind::DuplicateObservation, e);
                }
            }
            match self.order.check(t, line) {
                Step::Next => {}
                Step::Same(lp) => {
                    fault(
                        FaultKind::DuplicateFrame,
                        DatasetError::line(
                            path,
                            line,
                            format!(
                                "frame {t} again (first at line {lp}; the frame repeated or its \
                                 rows not contiguous): dropped"
                            ),
                        ),
                    );
                    continue;
                }
                Step::Back(tp, lp) => {
                    fault(
                        FaultKind::TimeBackwards,
                        DatasetError::line(
                            path,
                            line,
                            format!("frame {t} before frame {tp} (line {lp}): dropped"),
                        ),
                    );
                    continue;
                }
            }
            if obs.len() >= FROZEN_MIN_OBS && obs == self.prev {
                fault(
                    FaultKind::FrozenFrame,
                    DatasetError::line(
                        path,
                        line,
                        format!(
                            "frame {t} repeats the last frame (same ids at the same pixels): \
                             dropped"
                        ),
                    ),
                );
                continue;
            }
            self.prev.clone_from(&obs);
            return Some(Ok((t, obs)));
        }
    }

    /// The next group of rows with one stamp, with its first line; repeated feature ids are
    /// left out and their locations put in `dups`.
    fn read_frame(
        &mut self,
        dups: &mut Vec<DatasetError>,
    ) -> Option<Result<RawFrame, DatasetError>> {
        if let Some(e) = self.deferred.pop_front() {
            return Some(Err(e));
        }
        let (t, first, line) = match self.pending.take() {
            Some(p) => p,
            None => {
                if self.eof {
                    return None;
                }
                match self.next_row() {
                    None => {
                        self.eof = true;
                        return None;
                    }
                    Some(Err(e)) => return Some(Err(e)),
                    Some(Ok(r)) => r,
                }
            }
        };
        self.seen.clear();
        self.seen.insert(first.id);
        let mut obs = vec![first];
        loop {
            match self.next_row() {
                None => {
                    self.eof = true;
                    break;
                }
                Some(Err(e)) => self.deferred.push_back(e),
                Some(Ok((t2, o, l2))) => {
                    if t2 != t {
                        self.pending = Some((t2, o, l2));
                        break;
                    }
                    if self.seen.insert(o.id) {
                        obs.push(o);
                    } else {
                        dups.push(DatasetError::line(
                            self.lines.path(),
                            l2,
                            format!("feature {} observed twice in frame {t}", o.id),
                        ));
                    }
                }
            }
        }
        Some(Ok((t, obs, line)))
    }
}

/// Per-camera result of a features scan.
#[derive(Clone, Debug, Default)]
pub(crate) struct FeatureScan {
    pub frames: Span,
    pub observations: usize,
    pub stamps: Vec<i64>,
}

/// Reads a whole `features.csv` to check it.
pub(crate) fn scan_features(path: &Path, sink: &mut Sink) -> Option<FeatureScan> {
    let mut r = match FeatureCsv::open(path) {
        Ok(r) => r,
        Err(e) => {
            sink.error(e);
            return None;
        }
    };
    let mut out = FeatureScan::default();
    let mut faults = Vec::new();
    // the frames listed in order, frozen ones included (their stamps leave no gap)
    r.order.accepted_rows = Some(Vec::new());
    loop {
        let item = r.next_frame(&mut |k, e| faults.push((k, e)));
        // the stream meets these again and counts them there
        for (k, e) in faults.drain(..) {
            if !sink.strict {
                sink.fault(k, e);
            }
        }
        match item {
            None => break,
            Some(Ok((t, obs))) => {
                out.frames.push(t);
                out.stamps.push(t);
                out.observations += obs.len();
            }
            Some(Err(e)) => {
                // a bad row: lint goes on with the next row
                sink.error(e);
                if sink.stop() {
                    return None;
                }
            }
        }
    }
    if let Some(e) = r.order.unsorted(path, "frame") {
        sink.error(e);
        if sink.strict {
            return None;
        }
    }
    if out.frames.count == 0 {
        sink.error(DatasetError::file(path, "no feature observations"));
        return None;
    }
    frame_gaps(path, r.order.accepted_rows.as_deref().unwrap_or(&[]), sink);
    Some(out)
}

/// Feature frames of all cameras merged by stamp, and merged with the IMU in time order (IMU
/// first on equal stamps).
pub(crate) struct FeatureMerge {
    imu: Option<ImuCsv>,
    cams: Vec<FeatureCsv>,
    faults: Arc<Mutex<FaultLog>>,
    imu_next: Option<measurement::ImuSample>,
    cam_next: Vec<Option<(i64, Vec<FeatureObs>)>>,
    cam_done: Vec<bool>,
}

impl FeatureMerge {
    pub fn open(
        imu: Option<&Path>,
        cams: &[PathBuf],
        faults: Arc<Mutex<FaultLog>>,
    ) -> Result<Self, DatasetError> {
        Ok(FeatureMerge {
            imu: imu.map(ImuCsv::open).transpose()?,
            cams: cams
                .iter()
                .map(|p| FeatureCsv::open(p))
                .collect::<Result<_, _>>()?,
            faults,
            imu_next: None,
            cam_next: vec![None; cams.len()],
            cam_done: vec![false; cams.len()],
        })
    }

    pub fn next_item(&mut self) -> Option<Result<Measurement, DatasetError>> {
        while self.imu_next.is_none() {
            match self.imu.as_mut().and_then(ImuCsv::next_item) {
                None => {
                    self.imu = None;
                    break;
                }
                Some(Ok(ImuItem::Sample(s))) => self.imu_next = Some(s),
                Some(Ok(ImuItem::Dropped(kind, e))) => lock(&self.faults).record(kind, e),
                Some(Err(e)) => return Some(Err(e)),
            }
        }
        for k in 0..self.cams.len() {
            if self.cam_next[k].is_none() && !self.cam_done[k] {
                let faults = &self.faults;
                let mut fault = |kind, e| lock(faults).record(kind, e);
                match self.cams[k].next_frame(&mut fault) {
                    None => self.cam_done[k] = true,
                    Some(Ok(f)) => self.cam_next[k] = Some(f),
                    Some(Err(e)) => return Some(Err(e)),
                }
            }
        }
        let t_cam = self.cam_next.iter().flatten().map(|(t, _)| *t).min();
        let imu_first = match (&self.imu_next, t_cam) {
            (None, None) => return None,
            (Some(s), Some(t)) => s.t_ns <= t,
            (Some(_), None) => true,
            (None, Some(_)) => false,
        };
        if imu_first {
            return self.imu_next.take().map(|s| Ok(Measurement::Imu(s)));
        }
        match t_cam {
            None => None,
            Some(t) => {
                let cams = self
                    .cam_next
                    .iter_mut()
                    .map(|slot| match slot {
                        Some((tk, _)) if *tk == t => {
                            slot.take().map(|(_, o)| o).unwrap_or_default()
                        }
                        _ => Vec::new(),
                    })
                    .collect();
                Some(Ok(Measurement::Features(FeatureFrame { t_ns: t, cams })))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn writer_and_reader_agree() {
        let d = tempfile::tempdir().unwrap();
        let frames: Vec<FeatureFrame> = (0..5)
            .map(|k| FeatureFrame {
                t_ns: 1_000 + 100 * k,
                cams: vec![
                    (0..3)
                        .map(|i| FeatureObs {
                            id: (k + i) as u64,
                            uv: [10.0 + 0.1234 * i as f64, 20.0 - k as f64],
                        })
                        .collect(),
                    vec![FeatureObs {
                        id: 7,
                        uv: [1.5, 2.5],
                    }],
                ],
            })
            .collect();
        let mut w = StreamWriter::create(d.path(), &["cam0", "cam1"]).unwrap();
        let n: usize = frames.iter().map(|f| w.write_frame(f).unwrap()).sum();
        assert_eq!(n, 20);
        w.finish(&[[1.0, 2.0, 3.0]]).unwrap();
        for (k, cam) in ["cam0", "cam1"].iter().enumerate() {
            let mut r = FeatureCsv::open(&d.path().join(cam).join("features.csv")).unwrap();
            for f in &frames {
                let (t, obs) = r.next_frame(&mut |_, e| panic!("{e}")).unwrap().unwrap();
                assert_eq!(t, f.t_ns);
                assert_eq!(obs.len(), f.cams[k].len());
                for (a, b) in obs.iter().zip(&f.cams[k]) {
                    assert_eq!(a.id, b.id);
                    // written to 1/1000 px
                    assert!((a.uv[0] - b.uv[0]).abs() <= 5e-4 && (a.uv[1] - b.uv[1]).abs() <= 5e-4);
                }
            }
            assert!(r.next_frame(&mut |_, _| {}).is_none());
        }
        let lm = std::fs::read_to_string(d.path().join("landmarks.csv")).unwrap();
        assert_eq!(
            lm,
            format!("{LANDMARKS_HEADER}\n0,1.000000,2.000000,3.000000\n")
        );
    }

    use super::*;

    #[test]
    fn features_grouping_order_and_duplicates() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("features.csv");
        std::fs::write(
            &p,
            "timestamp,feature_id,u,v\n100,1,10.5,20\n100,2,11,21\n100,1,12,22\n200,1,13,23\n\
             150,3,1,1\n250,7,1,1\n300,4,nan,1\n300,5,1,1\n400,-1,1,1\n500,6,1,1\n",
        )
        .unwrap();
        let mut sink = Sink::new(false);
        let s = scan_features(&p, &mut sink).unwrap();
        let msgs: Vec<String> = sink.errors.iter().map(|e| e.to_string()).collect();
        assert!(msgs[0].contains(":8: u is not finite"), "{msgs:?}");
        assert!(
            msgs[1].contains(":10: feature_id '-1' is not a non-negative integer"),
            "{msgs:?}"
        );
        assert_eq!(msgs.len(), 2, "{msgs:?}");
        let f = &sink.faults;
        assert_eq!(f.count(FaultKind::DuplicateObservation), 1);
        let first: Vec<String> = f.first().iter().map(|x| x.error.to_string()).collect();
        assert!(
            first[0].contains(":4: feature 1 observed twice in frame 100"),
            "{first:?}"
        );
        // the frame stamped before the last one is dropped and counted (a clock jump back)
        assert_eq!(f.count(FaultKind::TimeBackwards), 1);
        assert!(
            first[1].contains(":6: frame 150 before frame 200 (line 5): dropped"),
            "{first:?}"
        );
        // 300 to 500: one frame of the usual 100 missing
        assert_eq!(f.count(FaultKind::FrameGap), 1);
        assert_eq!(s.stamps, [100, 200, 250, 300, 500]);
        assert_eq!(s.observations, 2 + 1 + 1 + 1 + 1);
    }

    #[test]
    fn repeated_and_frozen_frames_are_dropped_and_counted() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("features.csv");
        let frame = |t: i64, du: f64| -> String {
            (0..5)
                .map(|i| format!("{t},{i},{},{}\n", 10.0 * i as f64 + du, 20.0))
                .collect()
        };
        // 200 listed twice in a row (every row repeated), 200 again after it, 300 and 400 the
        // same pixels as 200 (frozen), 500 moves on
        let text = format!(
            "timestamp,feature_id,u,v\n{}{}{}{}{}{}{}",
            frame(100, 0.0),
            frame(200, 1.0),
            frame(200, 1.0),
            frame(300, 1.0),
            frame(400, 1.0),
            frame(500, 2.0),
            frame(500, 2.0).replace("500,", "600,"),
        );
        std::fs::write(&p, text).unwrap();
        let mut sink = Sink::new(false);
        let s = scan_features(&p, &mut sink).unwrap();
        assert!(sink.errors.is_empty(), "{:?}", sink.errors);
        let f = &sink.faults;
        assert_eq!(f.count(FaultKind::DuplicateFrame), 1);
        assert_eq!(f.count(FaultKind::DuplicateObservation), 0);
        assert_eq!(f.count(FaultKind::FrozenFrame), 3, "{:?}", f.counts());
        // frozen frames are listed frames: no gap
        assert_eq!(f.count(FaultKind::FrameGap), 0);
        assert_eq!(s.stamps, [100, 200, 500]);
    }

    #[test]
    fn merge_orders_imu_first_and_pairs_cameras() {
        let d = tempfile::tempdir().unwrap();
        let imu = d.path().join("imu.csv");
        std::fs::write(
            &imu,
            "#h\n100,0,0,0,0,0,9.8\n150,0,0,0,0,0,9.8\n200,0,0,0,0,0,9.8\n",
        )
        .unwrap();
        let c0 = d.path().join("c0.csv");
        let c1 = d.path().join("c1.csv");
        std::fs::write(
            &c0,
            "timestamp,feature_id,u,v\n100,1,1,1\n100,2,2,2\n200,3,3,3\n",
        )
        .unwrap();
        std::fs::write(&c1, "timestamp,feature_id,u,v\n100,1,5,5\n150,9,9,9\n").unwrap();
        let faults = Arc::new(Mutex::new(FaultLog::default()));
        let mut m = FeatureMerge::open(Some(&imu), &[c0, c1], faults).unwrap();
        let mut got = Vec::new();
        while let Some(x) = m.next_item() {
            got.push(x.unwrap());
        }
        let kinds: Vec<(char, i64)> = got
            .iter()
            .map(|x| match x {
                Measurement::Imu(s) => ('i', s.t_ns),
                Measurement::Features(f) => ('f', f.t_ns),
                Measurement::Images(_) => ('x', 0),
            })
            .collect();
        assert_eq!(
            kinds,
            [
                ('i', 100),
                ('f', 100),
                ('i', 150),
                ('f', 150),
                ('i', 200),
                ('f', 200)
            ]
        );
        let Measurement::Features(f) = &got[1] else {
            panic!()
        };
        assert_eq!(f.cams.len(), 2);
        assert_eq!(f.cams[0].iter().map(|o| o.id).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(
            f.cams[1],
            [FeatureObs {
                id: 1,
                uv: [5.0, 5.0]
            }]
        );
        let Measurement::Features(f) = &got[3] else {
            panic!()
        };
        assert!(f.cams[0].is_empty() && f.cams[1].len() == 1);
    }
}
