//! `rootvio run --mcap-out FILE`: the run as a Foxglove recording (MCAP, Foxglove's protobuf
//! schemas from the `foxglove` crate), streamed while the pipeline runs.
//!
//! Topics (frame ids `world`, `imu`, `cam0`, …):
//!
//! | topic | schema | messages |
//! |---|---|---|
//! | `/estimate/pose` | `foxglove.PoseInFrame` | one per estimate (`T_w_i`) |
//! | `/estimate/path` | `foxglove.PosesInFrame` | one, the whole trajectory (at the first estimate's time) |
//! | `/tf` | `foxglove.FrameTransform` | `world → imu` per estimate, `imu → camK` once |
//! | `/landmarks` | `foxglove.PointCloud` | one per estimate: the back end's landmarks (`world`) |
//! | `/ground_truth/pose` | `foxglove.PoseInFrame` | one per ground-truth pose (aligned to the estimate) |
//! | `/ground_truth/path` | `foxglove.PosesInFrame` | one |
//! | `/camK/image` | `foxglove.CompressedImage` (PNG; `foxglove.RawImage` mono16 for 16-bit images) | one per frame and camera (image datasets only) |
//! | `/camK/features` | `foxglove.ImageAnnotations` | the tracked features over it: points (green tracked, orange new) and their motion since the previous frame |
//!
//! The file is written to a temporary name beside the target and renamed into place by
//! [`McapOut::finish`]; dropped unfinished, the temporary file is removed. Both pipeline
//! threads write through one `Mutex` ([`Shared`]); nothing but the current chunk is buffered.

use crate::CliError;
use backend::{Backend, BackendError, Diagnostics, Estimate};
use foxglove::Encode;
use foxglove::bytes::Bytes;
use foxglove::schemas::{
    Color, CompressedImage, FrameTransform, ImageAnnotations, PackedElementField, Point2,
    PointCloud, PointsAnnotation, Pose, PoseInFrame, PosesInFrame, Quaternion, RawImage, Timestamp,
    Vector3, packed_element_field::NumericType, points_annotation::Type as PointsType,
};
use geometry::{SE3, Scalar};
use measurement::{FeatureFrame, ImageFrame, ImuSample, Pixels};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Topic names (see the module docs).
pub const ESTIMATE_POSE: &str = "/estimate/pose";
pub const ESTIMATE_PATH: &str = "/estimate/path";
pub const TF: &str = "/tf";
pub const LANDMARKS: &str = "/landmarks";
pub const GT_POSE: &str = "/ground_truth/pose";
pub const GT_PATH: &str = "/ground_truth/path";

/// `/camK/image`.
pub fn image_topic(cam: usize) -> String {
    format!("/cam{cam}/image")
}

/// `/camK/features`.
pub fn features_topic(cam: usize) -> String {
    format!("/cam{cam}/features")
}

/// The MCAP being written.
pub struct McapOut {
    w: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    tmp: PathBuf,
    /// Channel id and schema name per topic.
    channels: HashMap<String, (u16, String)>,
    seq: HashMap<u16, u32>,
    buf: Vec<u8>,
    /// The first write error; later writes are skipped and [`McapOut::finish`] returns it.
    error: Option<String>,
    /// Feature positions of the previous frame per camera (for the motion lines).
    prev: Vec<HashMap<u64, [f64; 2]>>,
    /// First estimate time and the trajectory so far (`/estimate/path` at the end).
    path_t0: Option<i64>,
    path_poses: Vec<Pose>,
}

/// The writer shared by the front-end and back-end threads.
pub type Shared = Arc<Mutex<McapOut>>;

fn stamp(t_ns: i64) -> Timestamp {
    let t = t_ns.max(0);
    Timestamp::new(
        (t / 1_000_000_000).min(u32::MAX as i64) as u32,
        (t % 1_000_000_000) as u32,
    )
}

fn pose(p: &SE3<f64>) -> Pose {
    let q = p.r.quaternion();
    Pose {
        position: Some(Vector3 {
            x: p.t.x,
            y: p.t.y,
            z: p.t.z,
        }),
        orientation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

fn transform(t_ns: i64, parent: &str, child: &str, p: &SE3<f64>) -> FrameTransform {
    let Pose {
        position,
        orientation,
    } = pose(p);
    FrameTransform {
        timestamp: Some(stamp(t_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: position,
        rotation: orientation,
    }
}

fn color(r: f64, g: f64, b: f64) -> Color {
    Color { r, g, b, a: 1.0 }
}

impl McapOut {
    /// Creates the temporary file beside `path` (zstd-compressed chunks).
    pub fn create(path: &Path) -> Result<Self, CliError> {
        let tmp = crate::cmd_run::temp_path(path)?;
        let err = |e: &dyn std::fmt::Display| CliError::Msg(format!("{}: {e}", path.display()));
        let f = File::create(&tmp).map_err(|e| err(&e))?;
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(f))
            .map_err(|e| {
                let _ = std::fs::remove_file(&tmp);
                err(&e)
            })?;
        Ok(Self {
            w: Some(w),
            path: path.to_path_buf(),
            tmp,
            channels: HashMap::new(),
            seq: HashMap::new(),
            buf: Vec::new(),
            error: None,
            prev: Vec::new(),
            path_t0: None,
            path_poses: Vec::new(),
        })
    }

    /// Into the form both pipeline threads write through.
    pub fn shared(self) -> Shared {
        Arc::new(Mutex::new(self))
    }

    /// Writes one message on `topic` (its channel and schema are added on first use), stamped
    /// `t_ns` (log and publish time).
    pub fn log<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) {
        if self.error.is_some() {
            return;
        }
        if let Err(e) = self.try_log(topic, t_ns, msg) {
            self.error = Some(e);
        }
    }

    fn try_log<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) -> Result<(), String> {
        let w = self.w.as_mut().ok_or("already finished")?;
        let s = T::get_schema().ok_or("a message type without a schema")?;
        let id = match self.channels.get(topic) {
            Some((id, name)) if *name == s.name => *id,
            Some((_, name)) => {
                return Err(format!("{topic}: {} after {name} messages", s.name));
            }
            None => {
                let sid = w
                    .add_schema(&s.name, &s.encoding, &s.data)
                    .map_err(|e| e.to_string())?;
                let id = w
                    .add_channel(sid, topic, &T::get_message_encoding(), &BTreeMap::new())
                    .map_err(|e| e.to_string())?;
                self.channels.insert(topic.to_string(), (id, s.name));
                id
            }
        };
        self.buf.clear();
        msg.encode(&mut self.buf).map_err(|e| e.to_string())?;
        let seq = self.seq.entry(id).or_insert(0);
        *seq += 1;
        let t = t_ns.max(0) as u64;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: *seq,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, &self.buf)
            .map_err(|e| e.to_string())
    }

    /// One image frame and the features tracked in it: per camera, the image and the
    /// annotations.
    pub fn log_frame(&mut self, frame: &ImageFrame, features: &FeatureFrame) {
        let t = frame.t_ns;
        if self.prev.len() < frame.images.len() {
            self.prev.resize_with(frame.images.len(), HashMap::new);
        }
        for (k, img) in frame.images.iter().enumerate() {
            let frame_id = format!("cam{k}");
            match &img.pixels {
                // 8-bit: PNG (a rendered 752×480 image: ~200 kB against 360 kB raw, which zstd
                // hardly shrinks, for ~3 ms of fast deflate)
                Pixels::U8(p) => {
                    match sim::render::encode_png(img.width as usize, img.height as usize, p) {
                        Ok(png) => self.log(
                            &image_topic(k),
                            t,
                            &CompressedImage {
                                timestamp: Some(stamp(t)),
                                frame_id,
                                data: Bytes::from(png),
                                format: "png".into(),
                            },
                        ),
                        Err(e) => {
                            self.error.get_or_insert_with(|| format!("cam{k} PNG: {e}"));
                        }
                    }
                }
                // 16-bit: raw little-endian mono16
                Pixels::U16(p) => self.log(
                    &image_topic(k),
                    t,
                    &RawImage {
                        timestamp: Some(stamp(t)),
                        frame_id,
                        width: img.width,
                        height: img.height,
                        encoding: "mono16".into(),
                        step: 2 * img.width,
                        data: Bytes::from(
                            p.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
                        ),
                    },
                ),
            }
            let obs = features.cams.get(k).map_or(&[][..], Vec::as_slice);
            let prev = &self.prev[k];
            let (tracked, new) = (color(0.1, 0.9, 0.2), color(1.0, 0.6, 0.0));
            let mut points = Vec::with_capacity(obs.len());
            let mut colors = Vec::with_capacity(obs.len());
            let mut motion = Vec::new();
            for o in obs {
                let p = Point2 {
                    x: o.uv[0],
                    y: o.uv[1],
                };
                match prev.get(&o.id) {
                    Some(q) => {
                        motion.push(Point2 { x: q[0], y: q[1] });
                        motion.push(p);
                        colors.push(tracked);
                    }
                    None => colors.push(new),
                }
                points.push(p);
            }
            let ann = ImageAnnotations {
                timestamp: Some(stamp(t)),
                points: vec![
                    PointsAnnotation {
                        timestamp: Some(stamp(t)),
                        r#type: PointsType::Points as i32,
                        points,
                        outline_colors: colors,
                        thickness: 4.0,
                        ..Default::default()
                    },
                    PointsAnnotation {
                        timestamp: Some(stamp(t)),
                        r#type: PointsType::LineList as i32,
                        points: motion,
                        outline_color: Some(tracked),
                        thickness: 1.5,
                        ..Default::default()
                    },
                ],
                ..Default::default()
            };
            self.log(&features_topic(k), t, &ann);
            self.prev[k] = obs.iter().map(|o| (o.id, o.uv)).collect();
        }
    }

    /// One estimate: its pose, the `world → imu` transform (and the camera extrinsics with
    /// the first one) and the back end's landmarks.
    pub fn log_estimate(
        &mut self,
        t_ns: i64,
        t_w_i: &SE3<f64>,
        t_i_c: &[SE3<f64>],
        landmarks: &[nalgebra::Vector3<f64>],
    ) {
        let p = pose(t_w_i);
        self.log(
            ESTIMATE_POSE,
            t_ns,
            &PoseInFrame {
                timestamp: Some(stamp(t_ns)),
                frame_id: "world".into(),
                pose: Some(p),
            },
        );
        self.log(TF, t_ns, &transform(t_ns, "world", "imu", t_w_i));
        if self.path_t0.is_none() {
            self.path_t0 = Some(t_ns);
            for (k, t) in t_i_c.iter().enumerate() {
                self.log(TF, t_ns, &transform(t_ns, "imu", &format!("cam{k}"), t));
            }
        }
        self.path_poses.push(p);
        let data: Vec<u8> = landmarks
            .iter()
            .flat_map(|l| [l.x as f32, l.y as f32, l.z as f32])
            .flat_map(f32::to_le_bytes)
            .collect();
        let field = |name: &str, offset: u32| PackedElementField {
            name: name.into(),
            offset,
            r#type: NumericType::Float32 as i32,
        };
        self.log(
            LANDMARKS,
            t_ns,
            &PointCloud {
                timestamp: Some(stamp(t_ns)),
                frame_id: "world".into(),
                pose: Some(pose(&SE3::identity())),
                point_stride: 12,
                fields: vec![field("x", 0), field("y", 4), field("z", 8)],
                data: Bytes::from(data),
            },
        );
    }

    /// The ground truth: every pose, and the whole path once, in the frame `gt_to_world` maps
    /// it into.
    pub fn log_ground_truth(&mut self, gt: &trajectory::Trajectory, gt_to_world: &SE3<f64>) {
        let mut poses = Vec::with_capacity(gt.poses.len());
        for s in &gt.poses {
            let p = pose(&(*gt_to_world * s.pose));
            self.log(
                GT_POSE,
                s.t_ns,
                &PoseInFrame {
                    timestamp: Some(stamp(s.t_ns)),
                    frame_id: "world".into(),
                    pose: Some(p),
                },
            );
            poses.push(p);
        }
        if let Some(first) = gt.poses.first() {
            self.log(
                GT_PATH,
                first.t_ns,
                &PosesInFrame {
                    timestamp: Some(stamp(first.t_ns)),
                    frame_id: "world".into(),
                    poses,
                },
            );
        }
    }

    /// Writes the estimated path and the summary, and renames the file into place.
    pub fn finish(mut self) -> Result<(), CliError> {
        if let Some(t0) = self.path_t0 {
            let poses = std::mem::take(&mut self.path_poses);
            self.log(
                ESTIMATE_PATH,
                t0,
                &PosesInFrame {
                    timestamp: Some(stamp(t0)),
                    frame_id: "world".into(),
                    poses,
                },
            );
        }
        let mut w = self.w.take().expect("finished once");
        let r = match self.error.take() {
            Some(e) => Err(e),
            None => w.finish().map(|_| ()).map_err(|e| e.to_string()),
        };
        drop(w);
        let r = r.and_then(|()| std::fs::rename(&self.tmp, &self.path).map_err(|e| e.to_string()));
        r.map_err(|e| CliError::Msg(format!("--mcap-out {}: {e}", self.path.display())))
    }
}

impl Drop for McapOut {
    /// Unfinished (an error before the end, or a failed finish): no temporary file is left.
    fn drop(&mut self) {
        if self.tmp.exists() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// A back end that records every estimate into the MCAP as it comes
/// ([`McapOut::log_estimate`]).
pub struct Recorded<'a, S: Scalar> {
    pub inner: &'a mut dyn Backend<S>,
    pub out: &'a Mutex<McapOut>,
    /// Camera extrinsics `T_i_c`.
    pub t_i_c: Vec<SE3<f64>>,
}

impl<S: Scalar> Backend<S> for Recorded<'_, S> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn variant(&self) -> String {
        self.inner.variant()
    }
    fn add_imu(&mut self, sample: &ImuSample) -> Result<(), BackendError> {
        self.inner.add_imu(sample)
    }
    fn add_frame(&mut self, frame: &FeatureFrame) -> Result<Option<Estimate<S>>, BackendError> {
        let r = self.inner.add_frame(frame);
        if let Ok(Some(e)) = &r {
            let lms = self.inner.landmarks();
            let t_w_i = e.state.t_w_i.cast::<f64>();
            let mut out = self.out.lock().unwrap_or_else(|p| p.into_inner());
            out.log_estimate(e.t_ns, &t_w_i, &self.t_i_c, &lms);
        }
        r
    }
    fn reset(&mut self, why: &str) {
        self.inner.reset(why)
    }
    fn diagnostics(&self) -> &Diagnostics {
        self.inner.diagnostics()
    }
    fn landmarks(&self) -> Vec<nalgebra::Vector3<f64>> {
        self.inner.landmarks()
    }
    fn time_offset_ns(&self) -> Option<i64> {
        self.inner.time_offset_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_msg() -> PoseInFrame {
        PoseInFrame {
            timestamp: Some(stamp(1_500_000_000)),
            frame_id: "world".into(),
            pose: Some(pose(&SE3::identity())),
        }
    }

    #[test]
    fn finish_renames_and_errors_leave_no_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.mcap");
        let mut m = McapOut::create(&p).unwrap();
        m.log(ESTIMATE_POSE, 1_500_000_000, &pose_msg());
        m.log(ESTIMATE_POSE, -5, &pose_msg());
        m.finish().unwrap();
        let buf = std::fs::read(&p).unwrap();
        let s = mcap::Summary::read(&buf).unwrap().unwrap();
        assert_eq!(s.channels.len(), 1);
        let st = s.stats.unwrap();
        assert_eq!((st.message_count, st.message_start_time), (2, 0));
        assert_eq!(st.message_end_time, 1_500_000_000);
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        assert_eq!(
            (stamp(1_500_000_001).sec(), stamp(1_500_000_001).nsec()),
            (1, 500_000_001)
        );

        // a second schema on a topic is refused: the old file stays, no temporary file is left
        let mut m = McapOut::create(&p).unwrap();
        m.log(ESTIMATE_POSE, 0, &pose_msg());
        m.log(
            ESTIMATE_POSE,
            1,
            &transform(1, "world", "imu", &SE3::identity()),
        );
        let e = m.finish().unwrap_err().to_string();
        assert!(
            e.contains("foxglove.FrameTransform after foxglove.PoseInFrame"),
            "{e}"
        );
        assert_eq!(std::fs::read(&p).unwrap(), buf);
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        // dropped unfinished: nothing left either
        let q = d.path().join("b.mcap");
        drop(McapOut::create(&q).unwrap());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }
}
