//! Image decoding ahead of the consumer on one worker thread, through a bounded channel, and the
//! time-ordered merge of those frames with an IMU stream.

use crate::csv::{ImuCsv, ImuItem};
use crate::error::{DatasetError, FaultKind, FaultLog};
use crate::image::decode_png;
use crossbeam_channel::{Receiver, bounded};
use measurement::{ImageFrame, Measurement};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

/// Frames decoded ahead at most (each holds one image per camera).
pub(crate) const QUEUE_FRAMES: usize = 4;

/// One synchronized frame to decode: its stamp and one file per camera.
#[derive(Clone, Debug)]
pub(crate) struct FrameJob {
    pub t_ns: i64,
    pub files: Vec<PathBuf>,
}

pub(crate) fn lock(f: &Mutex<FaultLog>) -> std::sync::MutexGuard<'_, FaultLog> {
    f.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Decodes frames on a worker thread. Missing or corrupt images drop their frame (a fault);
/// an image whose size differs from the expected one ends the stream with an error.
pub(crate) struct ImageWorker {
    rx: Receiver<Result<ImageFrame, DatasetError>>,
    handle: Option<JoinHandle<()>>,
    dataset: PathBuf,
    finished: bool,
}

impl ImageWorker {
    /// `sizes[k]`: the (width, height) camera k must have.
    pub fn spawn(
        dataset: PathBuf,
        jobs: Arc<[FrameJob]>,
        sizes: Vec<(u32, u32)>,
        faults: Arc<Mutex<FaultLog>>,
    ) -> Self {
        let (tx, rx) = bounded(QUEUE_FRAMES);
        let handle = std::thread::Builder::new()
            .name("rootvio-image-decoder".into())
            .spawn(move || {
                let mut last: Option<Vec<u64>> = None;
                'jobs: for job in jobs.iter() {
                    let mut images = Vec::with_capacity(job.files.len());
                    for (k, file) in job.files.iter().enumerate() {
                        match decode_png(file) {
                            Ok(img) => {
                                if let Some(&(w, h)) = sizes.get(k)
                                    && (img.width, img.height) != (w, h) {
                                        let e = DatasetError::file(
                                            file,
                                            format!(
                                                "image is {}x{}, expected {w}x{h} (calibration / first image of cam{k})",
                                                img.width, img.height
                                            ),
                                        );
                                        let _ = tx.send(Err(e));
                                        return;
                                    }
                                images.push(img);
                            }
                            Err(msg) => {
                                lock(&faults).record(
                                    FaultKind::UnreadableImage,
                                    DatasetError::file(file, msg),
                                );
                                continue 'jobs;
                            }
                        }
                    }
                    // a frozen camera repeats its last frame bit for bit (a real sensor's
                    // noise never does); a constant image (black) is not taken for one
                    let sums: Vec<u64> = images.iter().map(image_hash).collect();
                    let varied = images.iter().any(|i| !constant(i));
                    if varied && last.as_ref() == Some(&sums) {
                        lock(&faults).record(
                            FaultKind::FrozenFrame,
                            DatasetError::file(
                                &job.files[0],
                                format!(
                                    "frame {} has the same images as the frame before it \
                                     (frozen camera): dropped",
                                    job.t_ns
                                ),
                            ),
                        );
                        continue 'jobs;
                    }
                    last = Some(sums);
                    let frame = ImageFrame {
                        t_ns: job.t_ns,
                        images,
                    };
                    if tx.send(Ok(frame)).is_err() {
                        return; // the consumer went away
                    }
                }
            });
        ImageWorker {
            rx,
            handle: handle.ok(),
            dataset,
            finished: false,
        }
    }

    /// The next decoded frame, `None` at the end.
    pub fn next_frame(&mut self) -> Option<Result<ImageFrame, DatasetError>> {
        if self.finished {
            return None;
        }
        if let Ok(r) = self.rx.recv() {
            return Some(r);
        }
        // channel closed: the worker finished, panicked, or could not be started
        self.finished = true;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(())) => None,
            _ => Some(Err(DatasetError::Worker {
                path: self.dataset.clone(),
            })),
        }
    }
}

/// A hash of an image's pixels (equal images, equal hashes): four independent multiply-xor
/// lanes over 8-byte words (SipHash took a tenth of the decoding thread's time; this is only a
/// frozen-frame test, not a defence against crafted collisions).
fn image_hash(img: &measurement::GrayImage) -> u64 {
    match &img.pixels {
        measurement::Pixels::U8(p) => fast_hash(img.width, img.height, p),
        measurement::Pixels::U16(p) => {
            let bytes: Vec<u8> = p.iter().flat_map(|v| v.to_le_bytes()).collect();
            fast_hash(img.width, img.height, &bytes)
        }
    }
}

fn fast_hash(width: u32, height: u32, bytes: &[u8]) -> u64 {
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mix = |h: u64, w: u64| (h ^ w).wrapping_mul(K).rotate_left(29);
    let mut lanes = [
        K ^ width as u64,
        K.rotate_left(17) ^ height as u64,
        K.rotate_left(31) ^ bytes.len() as u64,
        K.rotate_left(47),
    ];
    let mut blocks = bytes.chunks_exact(32);
    for b in blocks.by_ref() {
        for (k, l) in lanes.iter_mut().enumerate() {
            let w = u64::from_le_bytes(b[8 * k..8 * k + 8].try_into().expect("8 bytes"));
            *l = mix(*l, w);
        }
    }
    let mut tail = [0u8; 32];
    let rest = blocks.remainder();
    tail[..rest.len()].copy_from_slice(rest);
    for (k, l) in lanes.iter_mut().enumerate() {
        *l = mix(
            *l,
            u64::from_le_bytes(tail[8 * k..8 * k + 8].try_into().expect("8 bytes")),
        );
    }
    let h = lanes.iter().fold(0u64, |h, &l| mix(h, l));
    h ^ (h >> 32)
}

/// True when every pixel has the same value.
fn constant(img: &measurement::GrayImage) -> bool {
    match &img.pixels {
        measurement::Pixels::U8(p) => p.windows(2).all(|w| w[0] == w[1]),
        measurement::Pixels::U16(p) => p.windows(2).all(|w| w[0] == w[1]),
    }
}

/// Frames from a worker merged with IMU samples from a csv, in time order (IMU first on
/// equal stamps, so the sample at a frame's time precedes it).
pub(crate) struct ImageImuMerge {
    pub imu: Option<ImuCsv>,
    pub frames: ImageWorker,
    pub faults: Arc<Mutex<FaultLog>>,
    imu_next: Option<measurement::ImuSample>,
    frame_next: Option<ImageFrame>,
    imu_done: bool,
    frames_done: bool,
}

impl ImageImuMerge {
    pub fn new(imu: Option<ImuCsv>, frames: ImageWorker, faults: Arc<Mutex<FaultLog>>) -> Self {
        ImageImuMerge {
            imu_done: imu.is_none(),
            imu,
            frames,
            faults,
            imu_next: None,
            frame_next: None,
            frames_done: false,
        }
    }

    /// The next measurement; after an error the caller stops.
    pub fn next_item(&mut self) -> Option<Result<Measurement, DatasetError>> {
        while !self.imu_done && self.imu_next.is_none() {
            match self.imu.as_mut().and_then(ImuCsv::next_item) {
                None => self.imu_done = true,
                Some(Ok(ImuItem::Sample(s))) => self.imu_next = Some(s),
                Some(Ok(ImuItem::Dropped(kind, e))) => lock(&self.faults).record(kind, e),
                Some(Err(e)) => return Some(Err(e)),
            }
        }
        if !self.frames_done && self.frame_next.is_none() {
            match self.frames.next_frame() {
                None => self.frames_done = true,
                Some(Ok(f)) => self.frame_next = Some(f),
                Some(Err(e)) => return Some(Err(e)),
            }
        }
        let imu_first = match (&self.imu_next, &self.frame_next) {
            (Some(s), Some(f)) => s.t_ns <= f.t_ns,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => return None,
        };
        if imu_first {
            self.imu_next.take().map(|s| Ok(Measurement::Imu(s)))
        } else {
            self.frame_next.take().map(|f| Ok(Measurement::Images(f)))
        }
    }
}
