//! The pipeline between a time-ordered measurement stream and a [`Backend`]: feeds IMU samples,
//! holds each feature frame back until an IMU sample at or after its time has been fed (the
//! [`Backend`] contract), times every [`Backend::add_frame`] call and collects the estimates.
//!
//! Image datasets go through a [`FrontStage`] (the feature-tracking front end) first:
//! reader → front end → back end.
//!
//! Two modes with identical results: [`PipelineMode::Threaded`] reads the stream on its own
//! thread and runs the front end on another, with bounded channels between them (memory flat in
//! the sequence length; the front end tracks frame k+1 while the back end optimizes frame k), and
//! [`PipelineMode::SingleThread`] does everything inline (deterministic, for tests).

use crate::resources::{MsSummary, ResourceSampler};
use crate::{Backend, BackendError, Estimate};
use geometry::Scalar;
use measurement::{FeatureFrame, ImageFrame, Measurement};
use std::collections::VecDeque;
use std::fmt::Display;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How the stream is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PipelineMode {
    /// The reader runs on its own thread; at most `capacity` items wait in the channel.
    Threaded {
        /// Channel capacity (items), at least 1.
        capacity: usize,
    },
    /// Everything on the calling thread, in order.
    SingleThread,
}

impl Default for PipelineMode {
    fn default() -> Self {
        PipelineMode::Threaded { capacity: 256 }
    }
}

/// Image frames waiting between the reader and the front end at most (each holds one image per
/// camera; IMU samples pass through the same channel).
pub const IMAGE_QUEUE: usize = 8;

/// The front-end stage of the pipeline: image frame in, feature frame out. Implemented for
/// every `FnMut(&ImageFrame) -> Result<FeatureFrame, String> + Send`; an error ends the run
/// ([`PipelineError::FrontEnd`]).
pub trait FrontStage: Send {
    /// Tracks one frame.
    fn track(&mut self, frame: &ImageFrame) -> Result<FeatureFrame, String>;
}

impl<F: FnMut(&ImageFrame) -> Result<FeatureFrame, String> + Send> FrontStage for F {
    fn track(&mut self, frame: &ImageFrame) -> Result<FeatureFrame, String> {
        self(frame)
    }
}

/// The longest IMU gap (time between consecutive samples) VIO integrates across, ns: 1 s.
pub const DEFAULT_MAX_IMU_GAP_NS: i64 = 1_000_000_000;

/// Pipeline options.
#[derive(Clone, Copy, Debug)]
pub struct PipelineOptions {
    /// Threaded or single-thread.
    pub mode: PipelineMode,
    /// Visual odometry: frames are not held for IMU coverage and IMU samples are not fed.
    pub vo: bool,
    /// Camera-IMU clock offset, ns (`t_imu = t_cam + time_offset_ns`): a frame at camera time
    /// `t` waits for an IMU sample at or after `t + time_offset_ns`. A back end that estimates
    /// the offset online overrides it with its estimate ([`Backend::time_offset_ns`]).
    pub time_offset_ns: i64,
    /// When set (e.g. by a Ctrl-C handler), the run stops before the next item and returns
    /// what it has, with [`PipelineOutput::interrupted`].
    pub stop: Option<&'static AtomicBool>,
    /// VIO: two consecutive IMU samples further apart than this (ns) are an IMU gap (a fault,
    /// [`PipelineOutput::imu_gaps`]): the frames inside the gap are dropped (no IMU covers
    /// them) and the back end is [reset](Backend::reset), so it initializes again after the
    /// gap instead of integrating across it. `0`: no check.
    pub max_imu_gap_ns: i64,
    /// Keep every estimate in [`PipelineOutput::estimates`]. A caller that writes the
    /// estimates as they come (the CLI, through a wrapper around the back end) turns it off,
    /// so that memory does not grow with the sequence; [`PipelineOutput::estimates_n`] counts
    /// them either way.
    pub keep_estimates: bool,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            mode: PipelineMode::default(),
            vo: false,
            time_offset_ns: 0,
            max_imu_gap_ns: DEFAULT_MAX_IMU_GAP_NS,
            stop: None,
            keep_estimates: true,
        }
    }
}

/// Progress, given to the callback after every frame handed to the back end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Frames handed to [`Backend::add_frame`] so far (skipped ones included).
    pub frames_done: usize,
    /// Time of the last such frame, ns.
    pub t_ns: i64,
}

/// Why a run stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    /// The reader failed on an item; the message comes from the reader (file and line).
    #[error("{msg} (measurement {index} of the stream)")]
    Reader {
        /// 0-based index of the failing item in the stream.
        index: u64,
        /// The reader's message.
        msg: String,
    },
    /// The stream holds raw images and no front end was given.
    #[error(
        "the stream yields camera images (first at t = {t_ns} ns) but the pipeline has no \
         front end to track them"
    )]
    Images {
        /// Time of the first image frame, ns.
        t_ns: i64,
    },
    /// The front end failed on a frame.
    #[error("front end: {msg} (frame at t = {t_ns} ns)")]
    FrontEnd {
        /// Time of the frame, ns.
        t_ns: i64,
        /// The front end's message.
        msg: String,
    },
    /// The back end cannot go on.
    #[error("{source} (at t = {t_ns} ns)")]
    Backend {
        /// Time of the item the back end failed on, ns.
        t_ns: i64,
        /// The back end's error.
        source: BackendError,
    },
    /// The reader or front-end thread ended without saying why (it panicked).
    #[error("the measurement reader or front-end thread stopped unexpectedly")]
    ReaderThread,
}

/// What a run produced.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineOutput<S: Scalar> {
    /// Estimates in frame order (frames before initialization have none); empty unless
    /// [`PipelineOptions::keep_estimates`].
    pub estimates: Vec<Estimate<S>>,
    /// Estimates the back end returned (kept or not).
    pub estimates_n: usize,
    /// Wall time of each [`Backend::add_frame`] call that succeeded, ms (a bounded summary).
    pub frame_ms: MsSummary,
    /// Wall time of each [`FrontStage::track`] call, ms (empty without a front end).
    pub front_ms: MsSummary,
    /// RSS and back-end ms/frame once per minute of sequence time, and at the end.
    pub resources: Vec<crate::ResourceSample>,
    /// Frames handed to the back end (including those it rejected).
    pub frames: usize,
    /// IMU samples fed.
    pub imu_samples: u64,
    /// Items the back end rejected with [`BackendError::BadInput`] (frames and IMU samples).
    pub bad_input: u64,
    /// The first few rejections, one line each.
    pub bad_input_first: Vec<String>,
    /// IMU gaps longer than [`PipelineOptions::max_imu_gap_ns`] (each reset the back end).
    pub imu_gaps: u64,
    /// Frames dropped because they fell inside an IMU gap.
    pub imu_gap_frames: u64,
    /// The first few IMU gaps, one line each.
    pub imu_gap_first: Vec<String>,
    /// Shorter IMU gaps: intervals over [`IMU_DROPOUT_PERIODS`] nominal sample periods (the
    /// shortest interval seen) up to [`PipelineOptions::max_imu_gap_ns`], integrated across.
    pub imu_dropouts: u64,
    /// Frames with no feature observation in any camera (black or blank images, all features
    /// lost), handed to the back end all the same.
    pub no_feature_frames: u64,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// First and last measurement time of the stream, ns.
    pub span_ns: Option<(i64, i64)>,
    /// The run was stopped by [`PipelineOptions::stop`] before the end of the stream.
    pub interrupted: bool,
}

impl<S: Scalar> PipelineOutput<S> {
    fn new() -> Self {
        Self {
            estimates: Vec::new(),
            estimates_n: 0,
            frame_ms: MsSummary::new(),
            front_ms: MsSummary::new(),
            resources: Vec::new(),
            frames: 0,
            imu_samples: 0,
            bad_input: 0,
            bad_input_first: Vec::new(),
            imu_gaps: 0,
            imu_gap_frames: 0,
            imu_gap_first: Vec::new(),
            imu_dropouts: 0,
            no_feature_frames: 0,
            wall_s: 0.0,
            span_ns: None,
            interrupted: false,
        }
    }

    /// Duration of the processed data (first to last measurement), s.
    pub fn data_s(&self) -> f64 {
        self.span_ns
            .map(|(a, b)| (b - a) as f64 * 1e-9)
            .unwrap_or(0.0)
    }
}

/// Frames the back end rejects in a row ([`BackendError::BadInput`]) before the pipeline resets
/// it: a back end that refuses every frame from some point on (a factor it cannot build) starts
/// over instead of estimating nothing to the end.
pub const MAX_REJECTED_IN_A_ROW: u64 = 20;

/// An IMU interval longer than this many nominal sample periods is a dropout
/// ([`PipelineOutput::imu_dropouts`]).
pub const IMU_DROPOUT_PERIODS: i64 = 10;

/// Rejections kept in full in [`PipelineOutput::bad_input_first`].
pub const BAD_INPUT_KEEP: usize = 20;

/// The consumer side: everything after the reader.
struct Feeder<'a, S: Scalar, B: Backend<S> + ?Sized> {
    backend: &'a mut B,
    opts: PipelineOptions,
    pending: VecDeque<FeatureFrame>,
    /// Time of the last IMU sample seen, ns.
    last_imu: Option<i64>,
    /// The shortest positive IMU interval seen, ns (the nominal sample period).
    imu_period: Option<i64>,
    /// Frames rejected in a row.
    rejected_in_a_row: u64,
    resources: ResourceSampler,
    out: PipelineOutput<S>,
    progress: &'a mut dyn FnMut(Progress),
}

impl<S: Scalar, B: Backend<S> + ?Sized> Feeder<'_, S, B> {
    fn reject(&mut self, what: String) {
        self.out.bad_input += 1;
        if self.out.bad_input_first.len() < BAD_INPUT_KEEP {
            self.out.bad_input_first.push(what);
        }
    }

    fn push(&mut self, m: Measurement) -> Result<(), PipelineError> {
        let t = m.t_ns();
        self.out.span_ns = Some(match self.out.span_ns {
            None => (t, t),
            Some((a, b)) => (a.min(t), b.max(t)),
        });
        match m {
            Measurement::Images(f) => Err(PipelineError::Images { t_ns: f.t_ns }),
            Measurement::Features(f) => {
                self.pending.push_back(f);
                if self.opts.vo {
                    self.release(i64::MAX)?;
                }
                Ok(())
            }
            Measurement::Imu(s) => {
                if self.opts.vo {
                    return Ok(());
                }
                if let Some(prev) = self.last_imu
                    && self.opts.max_imu_gap_ns > 0
                    && s.t_ns - prev > self.opts.max_imu_gap_ns
                {
                    self.imu_gap(prev, Some(s.t_ns));
                } else if let Some(prev) = self.last_imu {
                    self.imu_interval(s.t_ns - prev);
                }
                self.last_imu = Some(self.last_imu.map_or(s.t_ns, |p| p.max(s.t_ns)));
                match self.backend.add_imu(&s) {
                    Ok(()) => self.out.imu_samples += 1,
                    Err(BackendError::BadInput(msg)) => {
                        self.reject(format!("IMU sample at t = {} ns: {msg}", s.t_ns))
                    }
                    Err(e) => {
                        return Err(PipelineError::Backend {
                            t_ns: s.t_ns,
                            source: e,
                        });
                    }
                }
                self.release(s.t_ns)
            }
        }
    }

    /// An IMU gap from `prev` to `next` (ns; `None`: the IMU ended at `prev`): the frames
    /// waiting inside it have no IMU and are dropped, and the back end starts over, so that it
    /// never integrates across the gap.
    fn imu_gap(&mut self, prev: i64, next: Option<i64>) {
        let (off, gap) = (self.time_offset_ns(), self.opts.max_imu_gap_ns);
        let before = self.pending.len();
        let what = match next {
            Some(next) => {
                self.pending.retain(|f| f.t_ns.saturating_add(off) >= next);
                format!(
                    "IMU gap of {:.3} s (t = {prev} to {next} ns, more than {:.3} s): back end \
                     reset, {} frames inside the gap dropped",
                    (next - prev) as f64 * 1e-9,
                    gap as f64 * 1e-9,
                    before - self.pending.len()
                )
            }
            None => {
                let end = prev.saturating_add(gap);
                self.pending.retain(|f| f.t_ns.saturating_add(off) <= end);
                format!(
                    "the IMU ends at t = {prev} ns, more than {:.3} s before the last frame: {} \
                     frames after it dropped",
                    gap as f64 * 1e-9,
                    before - self.pending.len()
                )
            }
        };
        if next.is_some() {
            self.backend.reset(&what);
        }
        self.out.imu_gaps += 1;
        self.out.imu_gap_frames += (before - self.pending.len()) as u64;
        if self.out.imu_gap_first.len() < BAD_INPUT_KEEP {
            self.out.imu_gap_first.push(what);
        }
    }

    /// Counts an IMU interval `dt` (ns, within the gap limit) as a dropout when it is over
    /// [`IMU_DROPOUT_PERIODS`] nominal periods.
    fn imu_interval(&mut self, dt: i64) {
        if dt <= 0 {
            return;
        }
        let period = *self.imu_period.get_or_insert(dt);
        if dt > period.saturating_mul(IMU_DROPOUT_PERIODS) {
            self.out.imu_dropouts += 1;
        } else if dt < period {
            self.imu_period = Some(dt);
        }
    }

    /// The camera–IMU offset now: the back end's estimate, else the configured one.
    fn time_offset_ns(&self) -> i64 {
        self.backend
            .time_offset_ns()
            .unwrap_or(self.opts.time_offset_ns)
    }

    /// Hands every pending frame whose IMU time is at or before `t_imu` to the back end.
    fn release(&mut self, t_imu: i64) -> Result<(), PipelineError> {
        while let Some(f) = self.pending.front() {
            // the offset is read again for every frame: the previous one may have moved it
            if t_imu != i64::MAX && f.t_ns.saturating_add(self.time_offset_ns()) > t_imu {
                break;
            }
            let f = self.pending.pop_front().expect("front exists");
            self.frame(&f)?;
        }
        Ok(())
    }

    fn frame(&mut self, f: &FeatureFrame) -> Result<(), PipelineError> {
        if f.cams.iter().all(Vec::is_empty) {
            self.out.no_feature_frames += 1;
        }
        let t0 = Instant::now();
        let r = self.backend.add_frame(f);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.out.frames += 1;
        match r {
            Ok(e) => {
                self.rejected_in_a_row = 0;
                self.out.frame_ms.push(ms);
                self.resources.frame(f.t_ns, ms);
                if let Some(e) = e {
                    self.out.estimates_n += 1;
                    if self.opts.keep_estimates {
                        self.out.estimates.push(e);
                    }
                }
            }
            Err(BackendError::BadInput(msg)) => {
                self.rejected_in_a_row += 1;
                if self.rejected_in_a_row == MAX_REJECTED_IN_A_ROW {
                    self.rejected_in_a_row = 0;
                    self.backend.reset(&format!(
                        "{MAX_REJECTED_IN_A_ROW} frames rejected in a row, the last at t = {} ns: \
                         {msg}",
                        f.t_ns
                    ));
                }
                self.reject(format!("frame at t = {} ns: {msg}", f.t_ns))
            }
            Err(e) => {
                return Err(PipelineError::Backend {
                    t_ns: f.t_ns,
                    source: e,
                });
            }
        }
        (self.progress)(Progress {
            frames_done: self.out.frames,
            t_ns: f.t_ns,
        });
        Ok(())
    }

    /// End of stream, VIO: frames more than the gap limit after the last IMU sample have no
    /// IMU either; they are dropped and counted as a gap.
    fn end_of_stream_gap(&mut self) {
        if let Some(last) = self.last_imu
            && !self.opts.vo
            && self.opts.max_imu_gap_ns > 0
            && self.pending.back().is_some_and(|f| {
                f.t_ns.saturating_add(self.time_offset_ns())
                    > last.saturating_add(self.opts.max_imu_gap_ns)
            })
        {
            self.imu_gap(last, None);
        }
    }
}

/// Runs `backend` over `stream` (time-ordered), see the module docs. `progress` is called after
/// every frame. Reader errors stop the run ([`PipelineError::Reader`] with the reader's message);
/// [`BackendError::BadInput`] is counted and the item skipped; [`BackendError::Fatal`] stops.
/// A stream with images needs [`run_pipeline_with_front`].
///
/// Pass `&mut iter` to keep the iterator (e.g. to read its fault counts afterwards).
pub fn run_pipeline<S, B, I, E>(
    backend: &mut B,
    stream: I,
    opts: &PipelineOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<PipelineOutput<S>, PipelineError>
where
    S: Scalar,
    B: Backend<S> + ?Sized,
    I: Iterator<Item = Result<Measurement, E>> + Send,
    E: Display,
{
    match run_pipeline_with_front(backend, stream, None, opts, progress) {
        (out, None) => Ok(out),
        (_, Some(e)) => Err(e),
    }
}

/// What travels down the channels: a measurement, or why the stage before stopped.
type Item = Result<Measurement, PipelineError>;

/// The front end applied to one item: images become features (timed into `ms`), the rest
/// passes; without a front end images are [`PipelineError::Images`].
fn front_item(front: &mut Option<&mut dyn FrontStage>, m: Measurement, ms: &mut MsSummary) -> Item {
    match (m, front) {
        (Measurement::Images(f), Some(fe)) => {
            let t0 = Instant::now();
            let r = fe.track(&f);
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
            r.map(Measurement::Features)
                .map_err(|msg| PipelineError::FrontEnd { t_ns: f.t_ns, msg })
        }
        (Measurement::Images(f), None) => Err(PipelineError::Images { t_ns: f.t_ns }),
        (m, _) => Ok(m),
    }
}

/// [`run_pipeline`] with an optional front end for image streams (on its own thread in
/// [`PipelineMode::Threaded`], between two bounded channels; inline otherwise). Returns what
/// the run produced in every case, with the error that stopped it, if any (so a caller can
/// still write the trajectory so far, marked partial).
pub fn run_pipeline_with_front<S, B, I, E>(
    backend: &mut B,
    stream: I,
    mut front: Option<&mut dyn FrontStage>,
    opts: &PipelineOptions,
    progress: &mut dyn FnMut(Progress),
) -> (PipelineOutput<S>, Option<PipelineError>)
where
    S: Scalar,
    B: Backend<S> + ?Sized,
    I: Iterator<Item = Result<Measurement, E>> + Send,
    E: Display,
{
    let start = Instant::now();
    let mut feeder = Feeder {
        backend,
        opts: *opts,
        pending: VecDeque::new(),
        last_imu: None,
        imu_period: None,
        rejected_in_a_row: 0,
        resources: ResourceSampler::default(),
        out: PipelineOutput::new(),
        progress,
    };
    let reader_err = |index: usize, e: &dyn Display| PipelineError::Reader {
        index: index as u64,
        msg: e.to_string(),
    };
    let stopped = || opts.stop.is_some_and(|s| s.load(Ordering::Relaxed));
    let result = match opts.mode {
        PipelineMode::SingleThread => {
            let mut front_ms = MsSummary::new();
            let r = (|| {
                for (index, item) in stream.enumerate() {
                    if stopped() {
                        feeder.out.interrupted = true;
                        break;
                    }
                    let m = item.map_err(|e| reader_err(index, &e))?;
                    let m = front_item(&mut front, m, &mut front_ms)?;
                    feeder.push(m)?;
                }
                Ok(())
            })();
            feeder.out.front_ms = front_ms;
            r
        }
        PipelineMode::Threaded { capacity } => {
            let capacity = capacity.max(1);
            // images are large: few wait before the front end, more features after it
            let first_cap = if front.is_some() {
                capacity.min(IMAGE_QUEUE)
            } else {
                capacity
            };
            let (tx, rx) = crossbeam_channel::bounded::<Item>(first_cap);
            std::thread::scope(|scope| {
                let reader = scope.spawn(move || {
                    for (index, item) in stream.enumerate() {
                        let item = item.map_err(|e| reader_err(index, &e));
                        let stop = item.is_err();
                        // the consumer hung up (it stopped on an error): stop reading
                        if tx.send(item).is_err() || stop {
                            break;
                        }
                    }
                });
                let (rx, tracker) = match front {
                    None => (rx, None),
                    Some(fe) => {
                        let (tx2, rx2) = crossbeam_channel::bounded::<Item>(capacity);
                        let h = scope.spawn(move || {
                            let mut fe = Some(fe);
                            let mut ms = MsSummary::new();
                            for item in rx.iter() {
                                let item = item.and_then(|m| front_item(&mut fe, m, &mut ms));
                                let stop = item.is_err();
                                if tx2.send(item).is_err() || stop {
                                    break;
                                }
                            }
                            ms
                        });
                        (rx2, Some(h))
                    }
                };
                let consumed = (|| {
                    for item in rx.iter() {
                        if stopped() {
                            feeder.out.interrupted = true;
                            break;
                        }
                        feeder.push(item?)?;
                    }
                    Ok(())
                })();
                // hang up: the front-end and reader threads stop at their next send
                drop(rx);
                let front_ms = tracker.map(|h| h.join());
                let joined = reader.join();
                if let Some(Ok(ms)) = &front_ms {
                    feeder.out.front_ms.clone_from(ms);
                }
                let panicked = joined.is_err() || front_ms.is_some_and(|r| r.is_err());
                consumed.and(if panicked {
                    Err(PipelineError::ReaderThread)
                } else {
                    Ok(())
                })
            })
        }
    };
    // the frames still waiting for IMU go to the back end at the end of the stream (not after
    // an error or an interruption)
    let result = match result {
        Ok(()) if !feeder.out.interrupted => {
            feeder.end_of_stream_gap();
            feeder.release(i64::MAX)
        }
        r => r,
    };
    feeder.resources.finish();
    feeder.out.resources = std::mem::take(&mut feeder.resources.samples);
    feeder.out.wall_s = start.elapsed().as_secs_f64();
    (feeder.out, result.err())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Diagnostics;
    use imu::NavState;
    use measurement::{FeatureObs, ImuSample};
    use nalgebra::Vector3;

    /// Records what it was given; an estimate per frame with the last IMU time in `vel_w.x`.
    struct Fake {
        last_imu: Option<i64>,
        log: Vec<String>,
        diag: Diagnostics,
        bad_at: Option<i64>,
        /// Every frame from this time on is rejected, until a reset.
        bad_from: Option<i64>,
        fatal_at: Option<i64>,
        /// The back end's own time offset estimate, if any.
        offset: Option<i64>,
    }

    impl Fake {
        fn new() -> Self {
            Self {
                last_imu: None,
                log: Vec::new(),
                diag: Diagnostics::default(),
                bad_at: None,
                bad_from: None,
                fatal_at: None,
                offset: None,
            }
        }
    }

    impl Backend<f64> for Fake {
        fn name(&self) -> &'static str {
            "fake"
        }
        fn variant(&self) -> String {
            "test".into()
        }
        fn add_imu(&mut self, s: &ImuSample) -> Result<(), BackendError> {
            self.last_imu = Some(s.t_ns);
            self.log.push(format!("imu {}", s.t_ns));
            Ok(())
        }
        fn add_frame(&mut self, f: &FeatureFrame) -> Result<Option<Estimate<f64>>, BackendError> {
            self.log
                .push(format!("frame {} (imu {:?})", f.t_ns, self.last_imu));
            if self.bad_at == Some(f.t_ns) || self.bad_from.is_some_and(|t| f.t_ns >= t) {
                return Err(BackendError::BadInput("bad".into()));
            }
            if self.fatal_at == Some(f.t_ns) {
                return Err(BackendError::Fatal("boom".into()));
            }
            let mut state = NavState::identity(f.t_ns);
            state.vel_w = Vector3::new(self.last_imu.unwrap_or(-1) as f64, 0.0, 0.0);
            state.t_w_i.t = Vector3::new(f.t_ns as f64 * 1e-9, 0.0, 0.0);
            Ok(Some(Estimate {
                t_ns: f.t_ns,
                state,
                pose_cov: None,
            }))
        }
        fn reset(&mut self, why: &str) {
            self.last_imu = None;
            self.bad_from = None;
            self.log.push(format!("reset: {why}"));
        }
        fn diagnostics(&self) -> &Diagnostics {
            &self.diag
        }
        fn time_offset_ns(&self) -> Option<i64> {
            self.offset
        }
    }

    fn imu(t: i64) -> Measurement {
        Measurement::Imu(ImuSample {
            t_ns: t,
            gyro: Vector3::zeros(),
            accel: Vector3::new(0.0, 0.0, 9.81),
        })
    }

    fn frame(t: i64) -> Measurement {
        Measurement::Features(FeatureFrame {
            t_ns: t,
            cams: vec![vec![FeatureObs {
                id: 1,
                uv: [1.0, 2.0],
            }]],
        })
    }

    /// IMU at 0, 10, 20, …; frames at 5, 25, 30 (30 coincides with an IMU sample that comes
    /// after it in the stream), 100 (after the last IMU sample).
    fn stream() -> Vec<Measurement> {
        let mut v = Vec::new();
        for k in 0..=9 {
            let t = 10 * k;
            if t == 10 {
                v.push(frame(5));
            }
            if t == 30 {
                v.push(frame(25));
                v.push(frame(30));
            }
            v.push(imu(t));
        }
        v.push(frame(100));
        v
    }

    fn ok(v: Vec<Measurement>) -> impl Iterator<Item = Result<Measurement, String>> + Send {
        v.into_iter().map(Ok)
    }

    const SINGLE: PipelineOptions = PipelineOptions {
        mode: PipelineMode::SingleThread,
        vo: false,
        time_offset_ns: 0,
        stop: None,
        max_imu_gap_ns: DEFAULT_MAX_IMU_GAP_NS,
        keep_estimates: true,
    };

    #[test]
    fn rejections_in_a_row_reset_and_dropouts_and_empty_frames_are_counted() {
        // IMU every 10 ns with one 150 ns hole (a dropout), a frame after every sample; the
        // frame at 105 has no feature
        let mut v = Vec::new();
        for k in 0..60 {
            let t = 10 * k;
            if (110..250).contains(&t) {
                continue;
            }
            v.push(imu(t));
            v.push(if t == 100 {
                Measurement::Features(FeatureFrame {
                    t_ns: 105,
                    cams: vec![Vec::new()],
                })
            } else {
                frame(t)
            });
        }
        let mut b = Fake::new();
        b.bad_from = Some(300);
        let out = run_pipeline(&mut b, ok(v), &SINGLE, &mut |_| {}).unwrap();
        assert_eq!((out.imu_dropouts, out.no_feature_frames), (1, 1));
        // frames 300..490 rejected: the 20th in a row resets the back end, the rest go on
        assert_eq!(out.bad_input, MAX_REJECTED_IN_A_ROW);
        let reset = b
            .log
            .iter()
            .position(|l| l.starts_with("reset: 20 frames rejected"));
        assert!(reset.is_some(), "{:?}", b.log);
        assert!(out.estimates.iter().any(|e| e.t_ns == 500));
    }

    #[test]
    fn an_imu_gap_drops_its_frames_and_resets_the_back_end() {
        const S: i64 = 1_000_000_000;
        // IMU every 0.5 s up to 2 s, then from 3.5 s; frames at 1.2, 2.5 (in the gap), 3.6 s
        let mut v = Vec::new();
        for t in [0, S / 2, S, 3 * S / 2, 2 * S, 7 * S / 2, 4 * S] {
            if t == 2 * S {
                v.push(frame(6 * S / 5));
            }
            if t == 4 * S {
                v.push(frame(5 * S / 2));
                v.push(frame(18 * S / 5));
            }
            v.push(imu(t));
        }
        v.sort_by_key(Measurement::t_ns);
        for mode in [
            PipelineMode::SingleThread,
            PipelineMode::Threaded { capacity: 2 },
        ] {
            let mut b = Fake::new();
            let opts = PipelineOptions { mode, ..SINGLE };
            let out = run_pipeline(&mut b, ok(v.clone()), &opts, &mut |_| {}).unwrap();
            assert_eq!((out.imu_gaps, out.imu_gap_frames), (1, 1));
            assert_eq!(out.estimates.len(), 2);
            let i = b
                .log
                .iter()
                .position(|l| l.starts_with("reset: IMU gap of 1.500 s"));
            assert!(i.is_some(), "{:?}", b.log);
            assert!(!b.log.iter().any(|l| l.starts_with("frame 2500000000")));
            // no check: the frame in the gap goes to the back end
            let mut b = Fake::new();
            let opts = PipelineOptions {
                mode,
                max_imu_gap_ns: 0,
                ..SINGLE
            };
            let out = run_pipeline(&mut b, ok(v.clone()), &opts, &mut |_| {}).unwrap();
            assert_eq!((out.imu_gaps, out.estimates.len()), (0, 3));
        }
    }

    #[test]
    fn frames_wait_until_imu_covers_them() {
        let mut b = Fake::new();
        let mut seen = Vec::new();
        let out = run_pipeline(&mut b, ok(stream()), &SINGLE, &mut |p| {
            seen.push(p.frames_done)
        })
        .unwrap();
        let frames: Vec<&String> = b.log.iter().filter(|l| l.starts_with("frame")).collect();
        assert_eq!(
            frames,
            [
                "frame 5 (imu Some(10))",
                "frame 25 (imu Some(30))",
                "frame 30 (imu Some(30))",
                "frame 100 (imu Some(90))",
            ]
        );
        assert_eq!(seen, [1, 2, 3, 4]);
        assert_eq!((out.frames, out.imu_samples, out.bad_input), (4, 10, 0));
        assert_eq!((out.estimates.len(), out.estimates_n), (4, 4));
        assert_eq!(out.frame_ms.len(), 4);
        assert_eq!(out.span_ns, Some((0, 100)));
        // one resource sample at the end (less than a minute of data)
        assert_eq!(out.resources.len(), 1);
        assert_eq!(out.resources[0].frames, 4);
        // estimates not kept: counted only, the rest the same
        let opts = PipelineOptions {
            keep_estimates: false,
            ..SINGLE
        };
        let lean = run_pipeline(&mut Fake::new(), ok(stream()), &opts, &mut |_| {}).unwrap();
        assert_eq!((lean.estimates.len(), lean.estimates_n), (0, 4));
        assert_eq!(
            (lean.frames, lean.imu_samples),
            (out.frames, out.imu_samples)
        );
        assert!((out.data_s() - 1e-7).abs() < 1e-15);

        // a time offset moves the release point: frame 5 + 10 waits for IMU 20
        let mut b = Fake::new();
        let opts = PipelineOptions {
            time_offset_ns: 10,
            ..SINGLE
        };
        run_pipeline(&mut b, ok(stream()), &opts, &mut |_| {}).unwrap();
        assert!(
            b.log.contains(&"frame 5 (imu Some(20))".to_string()),
            "{:?}",
            b.log
        );
        // the back end's own estimate wins over the configured offset
        let mut b = Fake::new();
        b.offset = Some(20);
        run_pipeline(&mut b, ok(stream()), &opts, &mut |_| {}).unwrap();
        assert!(
            b.log.contains(&"frame 5 (imu Some(30))".to_string()),
            "{:?}",
            b.log
        );

        // VO: frames go at once, IMU is not fed
        let mut b = Fake::new();
        let opts = PipelineOptions { vo: true, ..SINGLE };
        let out = run_pipeline(&mut b, ok(stream()), &opts, &mut |_| {}).unwrap();
        assert_eq!(out.imu_samples, 0);
        assert!(
            b.log.iter().all(|l| l.ends_with("(imu None)")),
            "{:?}",
            b.log
        );
    }

    #[test]
    fn threaded_and_single_thread_agree() {
        let long: Vec<Measurement> = (0..2000)
            .flat_map(|k| {
                let t = 1_000_000 * k;
                if k % 10 == 3 {
                    vec![frame(t), imu(t)]
                } else {
                    vec![imu(t)]
                }
            })
            .collect();
        let mut a = Fake::new();
        let ra = run_pipeline(&mut a, ok(long.clone()), &SINGLE, &mut |_| {}).unwrap();
        for capacity in [1, 4, 1000] {
            let mut b = Fake::new();
            let opts = PipelineOptions {
                mode: PipelineMode::Threaded { capacity },
                ..SINGLE
            };
            let rb = run_pipeline(&mut b, ok(long.clone()), &opts, &mut |_| {}).unwrap();
            assert_eq!(ra.estimates, rb.estimates);
            assert_eq!(a.log, b.log);
            assert_eq!((ra.frames, ra.imu_samples), (rb.frames, rb.imu_samples));
        }
        assert_eq!(ra.estimates.len(), 200);
    }

    #[test]
    fn reader_errors_stop_the_run_with_the_readers_message() {
        for mode in [
            PipelineMode::SingleThread,
            PipelineMode::Threaded { capacity: 2 },
        ] {
            let items: Vec<Result<Measurement, String>> = vec![
                Ok(imu(0)),
                Ok(frame(5)),
                Ok(imu(10)),
                Err("imu0/data.csv:4: expected 7 columns".into()),
                Ok(imu(20)),
            ];
            let mut b = Fake::new();
            let opts = PipelineOptions { mode, ..SINGLE };
            let e = run_pipeline(&mut b, items.into_iter(), &opts, &mut |_| {}).unwrap_err();
            assert_eq!(
                e,
                PipelineError::Reader {
                    index: 3,
                    msg: "imu0/data.csv:4: expected 7 columns".into()
                }
            );
            assert!(e.to_string().starts_with("imu0/data.csv:4: "), "{e}");
            assert!(!b.log.contains(&"imu 20".to_string()));
        }
    }

    #[test]
    fn images_are_a_clear_error_and_backend_errors_are_handled() {
        for mode in [
            PipelineMode::SingleThread,
            PipelineMode::Threaded { capacity: 2 },
        ] {
            let opts = PipelineOptions { mode, ..SINGLE };
            let img = Measurement::Images(measurement::ImageFrame {
                t_ns: 7,
                images: Vec::new(),
            });
            let mut b = Fake::new();
            let e = run_pipeline(&mut b, ok(vec![imu(0), img]), &opts, &mut |_| {}).unwrap_err();
            assert_eq!(e, PipelineError::Images { t_ns: 7 });
            assert!(e.to_string().contains("front end"), "{e}");

            // BadInput: counted and skipped; Fatal: stops
            let mut b = Fake::new();
            b.bad_at = Some(25);
            let out = run_pipeline(&mut b, ok(stream()), &opts, &mut |_| {}).unwrap();
            assert_eq!((out.frames, out.estimates.len(), out.bad_input), (4, 3, 1));
            assert!(out.bad_input_first[0].contains("t = 25 ns"));
            let mut b = Fake::new();
            b.fatal_at = Some(25);
            let e = run_pipeline(&mut b, ok(stream()), &opts, &mut |_| {}).unwrap_err();
            assert!(matches!(e, PipelineError::Backend { t_ns: 25, .. }), "{e}");
            assert!(e.to_string().contains("boom"));
        }
    }

    #[test]
    fn the_front_stage_turns_images_into_features_in_order() {
        // images at the stream's frame times; the fake front end emits one feature whose id is
        // the frame time, and fails on t = 25 when asked to
        let images: Vec<Measurement> = stream()
            .into_iter()
            .map(|m| match m {
                Measurement::Features(f) => Measurement::Images(measurement::ImageFrame {
                    t_ns: f.t_ns,
                    images: Vec::new(),
                }),
                m => m,
            })
            .collect();
        let track = |fail: bool| {
            move |f: &measurement::ImageFrame| -> Result<FeatureFrame, String> {
                if fail && f.t_ns == 25 {
                    return Err("image size 10x10, calibration 752x480".into());
                }
                Ok(FeatureFrame {
                    t_ns: f.t_ns,
                    cams: vec![vec![FeatureObs {
                        id: f.t_ns as u64,
                        uv: [0.0, 0.0],
                    }]],
                })
            }
        };
        let mut reference = Fake::new();
        let r0 = run_pipeline(&mut reference, ok(stream()), &SINGLE, &mut |_| {}).unwrap();
        for mode in [
            PipelineMode::SingleThread,
            PipelineMode::Threaded { capacity: 1 },
            PipelineMode::Threaded { capacity: 64 },
        ] {
            let opts = PipelineOptions { mode, ..SINGLE };
            let mut b = Fake::new();
            let mut fe = track(false);
            let (out, err) = run_pipeline_with_front(
                &mut b,
                ok(images.clone()),
                Some(&mut fe),
                &opts,
                &mut |_| {},
            );
            assert_eq!(err, None);
            assert_eq!(b.log, reference.log, "{mode:?}");
            assert_eq!(out.estimates, r0.estimates);
            assert_eq!(out.front_ms.len(), 4);
            let mut b = Fake::new();
            let mut fe = track(true);
            let (partial, e) = run_pipeline_with_front(
                &mut b,
                ok(images.clone()),
                Some(&mut fe),
                &opts,
                &mut |_| {},
            );
            // what came before the failure is kept
            assert_eq!(partial.estimates.len(), 1);
            let e = e.unwrap();
            assert_eq!(
                e,
                PipelineError::FrontEnd {
                    t_ns: 25,
                    msg: "image size 10x10, calibration 752x480".into()
                }
            );
            assert!(!b.log.iter().any(|l| l.starts_with("frame 25")));
        }
    }

    #[test]
    fn a_stop_flag_ends_the_run_with_what_it_has() {
        static STOP: AtomicBool = AtomicBool::new(false);
        let long: Vec<Measurement> = (0..2000)
            .flat_map(|k| {
                let t = 1_000_000 * k;
                if k % 10 == 3 {
                    vec![frame(t), imu(t)]
                } else {
                    vec![imu(t)]
                }
            })
            .collect();
        for mode in [
            PipelineMode::SingleThread,
            PipelineMode::Threaded { capacity: 4 },
        ] {
            STOP.store(false, Ordering::Relaxed);
            let opts = PipelineOptions {
                mode,
                stop: Some(&STOP),
                ..SINGLE
            };
            let mut b = Fake::new();
            // the progress callback raises the flag after 50 frames, as a Ctrl-C would
            let (out, err) =
                run_pipeline_with_front(&mut b, ok(long.clone()), None, &opts, &mut |p| {
                    if p.frames_done == 50 {
                        STOP.store(true, Ordering::Relaxed);
                    }
                });
            assert_eq!(err, None);
            assert!(out.interrupted);
            assert_eq!(out.estimates.len(), 50, "{mode:?}");
        }
    }
}
