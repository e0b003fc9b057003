//! ROS 2 recordings in MCAP: `sensor_msgs/msg/Image` (mono8, mono16, rgb8, bgr8, rgba8,
//! bgra8 → gray) and `sensor_msgs/msg/Imu`, CDR-encoded, decoded with hand-written serde structs
//! and the `cdr` crate. Measurements are stamped with `header.stamp` (not the log time).
//!
//! Only channels with schema encoding `ros2msg` and message encoding `cdr` are usable: a ROS 1
//! `sensor_msgs/Imu` or a `wrong_format` channel is listed but never decoded. Channels are keyed
//! by id (two channels may share a topic).
//!
//! An MCAP carries no calibration a VIO can use, so it is read from the folder holding the file
//! (a rosbag2 folder: the `.mcap`, `metadata.yaml`, and here `kalibr_imucam_chain.yaml`,
//! `kalibr_imu_chain.yaml`, `state_groundtruth_estimate0/data.csv`), as `rootvio simulate
//! --format mcap` writes it.

use crate::csv::Span;
use crate::error::{DatasetError, FaultKind, FaultLog, Sink};
use crate::image::raw_to_gray;
use crate::worker::{QUEUE_FRAMES, lock};
use crate::{CameraStream, DatasetInfo, Format, ImuStream, OpenOptions, Source};
use crossbeam_channel::{Receiver, Sender, bounded};
use measurement::{GrayImage, ImageFrame, ImuSample, Measurement, Pixels};
use nalgebra::Vector3;
use serde::de::Deserializer;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const IMAGE_SCHEMA: &str = "sensor_msgs/msg/Image";
const IMU_SCHEMA: &str = "sensor_msgs/msg/Imu";

pub(crate) fn has_mcap_magic(path: &Path) -> bool {
    let mut buf = [0u8; 8];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut buf))
        .is_ok()
        && &buf == MAGIC
}

/// The one `.mcap` file of a rosbag2 folder.
pub(crate) fn find_mcap_in_dir(dir: &Path) -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap") && p.is_file())
        .collect();
    found.sort();
    (found.len() == 1).then(|| found.remove(0))
}

// ---------------------------------------------------------------- CDR message types

/// A CDR string (u32 length including the NUL, bytes, NUL), read as a byte sequence so that
/// a corrupt length cannot make the decoder allocate more than the message holds.
#[derive(Clone, Debug, Default, PartialEq)]
struct CdrString(String);

impl<'de> Deserialize<'de> for CdrString {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut bytes = Vec::<u8>::deserialize(d)?;
        if bytes.last() == Some(&0) {
            bytes.pop();
        }
        Ok(CdrString(String::from_utf8_lossy(&bytes).into_owned()))
    }
}

impl Serialize for CdrString {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut bytes = self.0.as_bytes().to_vec();
        bytes.push(0);
        bytes.serialize(s)
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

impl Time {
    fn ns(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    fn from_ns(t: i64) -> Self {
        Time {
            sec: t.div_euclid(1_000_000_000) as i32,
            nanosec: t.rem_euclid(1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: CdrString,
}

/// `sensor_msgs/msg/Image`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RosImage {
    header: Header,
    height: u32,
    width: u32,
    encoding: CdrString,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}

/// The leading fields of `sensor_msgs/msg/Image` (indexing without copying pixels).
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct RosImageHead {
    header: Header,
    height: u32,
    width: u32,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

/// `sensor_msgs/msg/Imu`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RosImu {
    header: Header,
    orientation: Quat,
    orientation_covariance: [f64; 9],
    angular_velocity: Vec3,
    angular_velocity_covariance: [f64; 9],
    linear_acceleration: Vec3,
    linear_acceleration_covariance: [f64; 9],
}

fn cdr_decode<'a, T: Deserialize<'a>>(data: &[u8]) -> Result<T, String> {
    cdr::deserialize_from(data, cdr::size::Bounded(data.len() as u64))
        .map_err(|e| format!("CDR decoding failed: {e}"))
}

fn decode_imu(data: &[u8]) -> Result<ImuSample, String> {
    let m: RosImu = cdr_decode(data)?;
    let (w, a) = (m.angular_velocity, m.linear_acceleration);
    let v = [w.x, w.y, w.z, a.x, a.y, a.z];
    if let Some(k) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("non-finite IMU value (component {k} of [w, a])"));
    }
    Ok(ImuSample {
        t_ns: m.header.stamp.ns(),
        gyro: Vector3::new(w.x, w.y, w.z),
        accel: Vector3::new(a.x, a.y, a.z),
    })
}

fn decode_image(data: &[u8]) -> Result<(i64, GrayImage), String> {
    let m: RosImage = cdr_decode(data)?;
    let img = raw_to_gray(
        m.width,
        m.height,
        &m.encoding.0,
        m.is_bigendian != 0,
        m.step,
        &m.data,
    )?;
    Ok((m.header.stamp.ns(), img))
}

// ---------------------------------------------------------------- channel table

/// What a channel carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TopicKind {
    /// `sensor_msgs/msg/Image` in CDR.
    Image,
    /// `sensor_msgs/msg/Imu` in CDR.
    Imu,
    /// Anything else (including ROS 1 or non-CDR sensor channels).
    Other,
}

/// One channel of an MCAP file.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    /// Channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/Image`, …), empty without schema.
    pub schema: String,
    /// Schema encoding (`ros2msg`, `ros1msg`, …).
    pub schema_encoding: String,
    /// Message encoding (`cdr`, `ros1`, …).
    pub message_encoding: String,
    /// Number of messages.
    pub messages: u64,
    /// What rootvio can read from it.
    pub kind: TopicKind,
}

/// Everything needed to stream the selected channels.
#[derive(Clone, Debug)]
pub(crate) struct McapPlan {
    path: PathBuf,
    /// Image channel ids, camera order, with topics.
    images: Vec<(u16, String)>,
    imu: Option<(u16, String)>,
    /// Expected size per camera.
    sizes: Vec<(u32, u32)>,
}

#[derive(Default)]
struct ChannelScan {
    info: Option<TopicInfo>,
    stamps: Vec<i64>,
    size: Option<(u32, u32)>,
}

fn kind_of(c: &mcap::Channel<'_>) -> TopicKind {
    let Some(s) = &c.schema else {
        return TopicKind::Other;
    };
    if s.encoding != "ros2msg" || c.message_encoding != "cdr" {
        return TopicKind::Other;
    }
    match s.name.as_str() {
        IMAGE_SCHEMA => TopicKind::Image,
        IMU_SCHEMA => TopicKind::Imu,
        _ => TopicKind::Other,
    }
}

/// MCAP opcode of the footer record (the last record before the closing magic).
const OP_FOOTER: u8 = 0x02;

/// MCAP opcode of a chunk record.
const OP_CHUNK: u8 = 0x06;

/// Checks one chunk record of `len` bytes at byte `pos`, `r` just after its record header, and
/// leaves `r` at the record's end. The mcap reader allocates (and fills) the chunk's declared
/// uncompressed size before decompressing into it, so a damaged size field below the record
/// limit cost hundreds of MB; here the chunk is decompressed as a stream into nothing, and its
/// declared size must be what it decompresses to.
fn check_chunk(
    path: &Path,
    r: &mut BufReader<&File>,
    pos: u64,
    len: u64,
) -> Result<(), DatasetError> {
    let bad = |what: String| {
        DatasetError::file(path, format!("corrupt MCAP: chunk at byte {pos}: {what}"))
    };
    let io = |e| DatasetError::io(path, e);
    // start, end, uncompressed size, uncompressed CRC, compression string length
    const FIXED: u64 = 8 + 8 + 8 + 4 + 4;
    if len < FIXED + 8 {
        return Err(bad(format!("{len} bytes, shorter than a chunk header")));
    }
    let mut fixed = [0u8; FIXED as usize];
    r.read_exact(&mut fixed).map_err(io)?;
    let uncompressed = u64::from_le_bytes(fixed[16..24].try_into().expect("8 bytes"));
    let name_len = u64::from(u32::from_le_bytes(
        fixed[28..32].try_into().expect("4 bytes"),
    ));
    if FIXED + name_len + 8 > len {
        return Err(bad(format!(
            "compression name of {name_len} bytes in a record of {len}"
        )));
    }
    let mut name = vec![0u8; name_len as usize];
    r.read_exact(&mut name).map_err(io)?;
    let mut size = [0u8; 8];
    r.read_exact(&mut size).map_err(io)?;
    let compressed = u64::from_le_bytes(size);
    let rest = len - FIXED - name_len - 8;
    if compressed > rest {
        return Err(bad(format!(
            "{compressed} compressed bytes declared, {rest} in the record"
        )));
    }
    let mut data = Read::take(&mut *r, compressed);
    let decoder: Box<dyn Read + '_> = match name.as_slice() {
        b"" => Box::new(&mut data),
        b"zstd" => Box::new(zstd::stream::read::Decoder::new(&mut data).map_err(io)?),
        b"lz4" => Box::new(lz4::Decoder::new(&mut data).map_err(io)?),
        // an unknown compression: the mcap reader names it
        _ => Box::new(std::io::empty()),
    };
    let known = matches!(name.as_slice(), b"" | b"zstd" | b"lz4");
    // one byte more than declared tells "more" from "as declared"
    let got = std::io::copy(
        &mut Read::take(decoder, uncompressed.saturating_add(1)),
        &mut std::io::sink(),
    );
    match got {
        _ if !known => {}
        Ok(n) if n == uncompressed => {}
        Ok(n) if n > uncompressed => {
            return Err(bad(format!(
                "declares {uncompressed} uncompressed bytes and holds more"
            )));
        }
        Ok(n) => {
            return Err(bad(format!(
                "declares {uncompressed} uncompressed bytes and holds {n}"
            )));
        }
        Err(e) => return Err(bad(format!("does not decompress: {e}"))),
    }
    // past what the decoder left of the compressed bytes, and the padding after them
    // (≤ len < file size, which fits in i64)
    let left = data.limit() + (rest - compressed);
    r.seek_relative(left as i64).map_err(io)?;
    Ok(())
}

/// Walks the top-level records (opcode, u64 length, content) and checks that each fits in the
/// rest of the file, so that no garbage length is ever allocated. Stops at the footer, or where
/// fewer than a record header's bytes remain (the MCAP reader reports what is wrong there).
fn check_record_lengths(path: &Path, f: &File, file_len: u64) -> Result<(), DatasetError> {
    let mut r = BufReader::with_capacity(1 << 16, f);
    let mut pos = 8u64; // after the magic
    r.seek(SeekFrom::Start(pos))
        .map_err(|e| DatasetError::io(path, e))?;
    let mut head = [0u8; 9];
    while file_len.saturating_sub(pos) >= 9 {
        r.read_exact(&mut head)
            .map_err(|e| DatasetError::io(path, e))?;
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let left = file_len - pos - 9;
        if len > left {
            return Err(DatasetError::file(
                path,
                format!(
                    "corrupt MCAP: record at byte {pos} (opcode 0x{:02x}) claims {len} bytes, \
                     the file has {file_len} bytes ({left} after the record header)",
                    head[0]
                ),
            ));
        }
        if head[0] == OP_FOOTER {
            break;
        }
        if head[0] == OP_CHUNK {
            check_chunk(path, &mut r, pos, len)?;
        } else {
            // len ≤ left < file size, which fits in i64
            r.seek_relative(len as i64)
                .map_err(|e| DatasetError::io(path, e))?;
        }
        pos += 9 + len;
    }
    Ok(())
}

fn open_reader(path: &Path) -> Result<mcap::io::MessageReader<BufReader<File>>, DatasetError> {
    let mut f = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    // Without a limit a garbage length field makes the mcap reader allocate it (capacity-
    // overflow panic or out of memory). Top-level records are checked against the file size
    // first; one decompressed from a chunk may be longer, but no camera image comes near 1 GiB.
    let len = f.metadata().map_err(|e| DatasetError::io(path, e))?.len();
    check_record_lengths(path, &f, len)?;
    f.rewind().map_err(|e| DatasetError::io(path, e))?;
    let limit = usize::try_from(len).unwrap_or(usize::MAX).max(1 << 30);
    // Chunk CRCs are checked before any message of the chunk is yielded: without the check a
    // damaged zstd chunk may decompress to garbage images without any error.
    let options = mcap::sans_io::linear_reader::LinearReaderOptions::default()
        .with_record_length_limit(limit)
        .with_prevalidate_chunk_crcs(true);
    Ok(mcap::io::MessageReader::new_with_options(
        BufReader::with_capacity(1 << 20, f),
        options,
    ))
}

/// Indexes an MCAP file: one pass over the messages, decoding only the headers of image and
/// IMU messages (lint mode decodes them fully).
pub(crate) fn scan(
    path: &Path,
    opts: &OpenOptions,
    sink: &mut Sink,
) -> Option<(DatasetInfo, Source)> {
    let file = mcap_file(path, sink)?;
    let lint = !sink.strict;
    let (rig, calib_files, ground_truth) = sidecars(&file, opts.rig.is_some(), lint, sink);
    if sink.stop() {
        return None;
    }
    let chans = index_channels(&file, lint, sink)?;
    let topics: Vec<TopicInfo> = chans.values().filter_map(|c| c.info.clone()).collect();
    let image_ids = choose_image_topics(&file, &topics, &opts.image_topics, sink)?;
    let imu_id = choose_imu_topic(&file, &topics, opts.imu_topic.as_deref(), sink)?;
    let topic_of = |id: u16| {
        chans
            .get(&id)
            .and_then(|c| c.info.as_ref())
            .map(|i| i.topic.clone())
            .unwrap_or_default()
    };
    let given = opts.rig.as_ref().or(rig.as_ref());
    let (cameras, sizes, frames) = camera_streams(&file, &chans, &image_ids, given, sink);
    let imu = imu_id.map(|id| {
        let mut st = chans[&id].stamps.clone();
        st.sort_unstable();
        let mut span = Span::default();
        st.iter().for_each(|&t| span.push(t));
        ImuStream {
            name: topic_of(id),
            samples: span,
        }
    });
    if opts.rig.is_none()
        && let (Some(r), Some(f)) = (&rig, calib_files.first())
        && r.cameras.len() < image_ids.len()
    {
        sink.error(DatasetError::file(
            f,
            format!(
                "calibrates {} camera(s), the recording has {} image topics (choose topics or pass a calibration)",
                r.cameras.len(),
                image_ids.len()
            ),
        ));
    }
    let plan = McapPlan {
        path: file.clone(),
        images: image_ids.iter().map(|&id| (id, topic_of(id))).collect(),
        imu: imu_id.map(|id| (id, topic_of(id))),
        sizes,
    };
    let info = DatasetInfo {
        format: Format::Mcap,
        root: file,
        rig,
        calib_files,
        ground_truth,
        cameras,
        frames,
        imu,
        topics,
    };
    Some((info, Source::Mcap(plan)))
}

/// The MCAP file of `path`: the file itself, or the only `.mcap` in the folder.
fn mcap_file(path: &Path, sink: &mut Sink) -> Option<PathBuf> {
    if !path.is_dir() {
        return Some(path.to_path_buf());
    }
    let found = find_mcap_in_dir(path);
    if found.is_none() {
        sink.error(DatasetError::file(
            path,
            "no single .mcap file in this folder",
        ));
    }
    found
}

/// One pass over the messages: per channel its description, the stamps of the image and IMU
/// messages that decode (others are faults) and the first image size. `None` when the file
/// is corrupt.
fn index_channels(file: &Path, lint: bool, sink: &mut Sink) -> Option<BTreeMap<u16, ChannelScan>> {
    let mut chans: BTreeMap<u16, ChannelScan> = BTreeMap::new();
    let reader = match open_reader(file) {
        Ok(r) => r,
        Err(e) => {
            sink.error(e);
            return None;
        }
    };
    for (read, msg) in reader.enumerate() {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                sink.error(DatasetError::file(
                    file,
                    format!("corrupt MCAP after {read} good messages: {e}"),
                ));
                return None;
            }
        };
        let c = &msg.channel;
        let entry = chans.entry(c.id).or_default();
        let info = entry.info.get_or_insert_with(|| topic_info(c));
        let index = info.messages;
        info.messages += 1;
        let stamp = match info.kind {
            TopicKind::Image if lint => decode_image(&msg.data).map(|(t, img)| {
                entry.size.get_or_insert((img.width, img.height));
                t
            }),
            TopicKind::Image => cdr_decode::<RosImageHead>(&msg.data).map(|h| {
                entry.size.get_or_insert((h.width, h.height));
                h.header.stamp.ns()
            }),
            TopicKind::Imu => decode_imu(&msg.data).map(|s| s.t_ns),
            TopicKind::Other => continue,
        };
        match stamp {
            Ok(t) => entry.stamps.push(t),
            Err(m) => sink.fault(
                FaultKind::UndecodableMessage,
                DatasetError::message(file, &c.topic, index, m),
            ),
        }
    }
    Some(chans)
}

/// The description of a channel, with no message counted yet.
fn topic_info(c: &mcap::Channel<'_>) -> TopicInfo {
    TopicInfo {
        id: c.id,
        topic: c.topic.clone(),
        schema: c
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default(),
        schema_encoding: c
            .schema
            .as_ref()
            .map(|s| s.encoding.clone())
            .unwrap_or_default(),
        message_encoding: c.message_encoding.clone(),
        messages: 0,
        kind: kind_of(c),
    }
}

/// The topics for an error message: `name [schema / encoding], ...`.
fn listing(topics: &[TopicInfo]) -> String {
    topics
        .iter()
        .map(|t| format!("{} [{} / {}]", t.topic, t.schema, t.message_encoding))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The channel id of a topic asked for by name, which must be of kind `want` (`what` names
/// it in the error).
fn find_topic(
    file: &Path,
    topics: &[TopicInfo],
    topic: &str,
    want: TopicKind,
    what: &str,
) -> Result<u16, DatasetError> {
    let t = topics
        .iter()
        .find(|t| t.topic == topic && t.kind == want)
        .or_else(|| topics.iter().find(|t| t.topic == topic));
    match t {
        Some(t) if t.kind == want => Ok(t.id),
        Some(t) => Err(DatasetError::message(
            file,
            topic,
            0,
            format!(
                "not a usable {what} topic: schema '{}' ({}), message encoding '{}' \
                 (rootvio reads {} in ros2msg / cdr)",
                t.schema,
                t.schema_encoding,
                t.message_encoding,
                if want == TopicKind::Image {
                    IMAGE_SCHEMA
                } else {
                    IMU_SCHEMA
                }
            ),
        )),
        None => Err(DatasetError::file(
            file,
            format!("no topic '{topic}'; the topics are: {}", listing(topics)),
        )),
    }
}

/// The image channels: the topics asked for, else every usable one by topic name. `None`
/// after an error (a topic not found or not an image, or no image topic at all).
fn choose_image_topics(
    file: &Path,
    topics: &[TopicInfo],
    asked: &[String],
    sink: &mut Sink,
) -> Option<Vec<u16>> {
    let ids: Vec<u16> = if asked.is_empty() {
        let mut v: Vec<&TopicInfo> = topics
            .iter()
            .filter(|t| t.kind == TopicKind::Image)
            .collect();
        v.sort_by(|a, b| a.topic.cmp(&b.topic));
        v.iter().map(|t| t.id).collect()
    } else {
        let mut v = Vec::new();
        for t in asked {
            match find_topic(file, topics, t, TopicKind::Image, "image") {
                Ok(id) => v.push(id),
                Err(e) => {
                    sink.error(e);
                    return None;
                }
            }
        }
        v
    };
    if ids.is_empty() {
        sink.error(DatasetError::file(
            file,
            format!(
                "no usable image topic ({IMAGE_SCHEMA} with ros2msg schema and cdr encoding); the topics are: {}",
                if topics.is_empty() { "none".to_string() } else { listing(topics) }
            ),
        ));
        return None;
    }
    Some(ids)
}

/// The IMU channel: the topic asked for, else the only usable one (`Some(None)` without any).
/// `None` after an error (not found, not an IMU, several candidates).
fn choose_imu_topic(
    file: &Path,
    topics: &[TopicInfo],
    asked: Option<&str>,
    sink: &mut Sink,
) -> Option<Option<u16>> {
    if let Some(t) = asked {
        return match find_topic(file, topics, t, TopicKind::Imu, "IMU") {
            Ok(id) => Some(Some(id)),
            Err(e) => {
                sink.error(e);
                None
            }
        };
    }
    let v: Vec<&TopicInfo> = topics.iter().filter(|t| t.kind == TopicKind::Imu).collect();
    if v.len() > 1 {
        sink.error(DatasetError::file(
            file,
            format!(
                "several IMU topics ({}); choose one",
                v.iter()
                    .map(|t| t.topic.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
        return None;
    }
    Some(v.first().map(|t| t.id))
}

/// Per image channel its stream (stamps sorted, duplicates merged) and size (the
/// calibration's, checked against the first image's), and the synchronized frames: the
/// stamps present in every camera.
fn camera_streams(
    file: &Path,
    chans: &BTreeMap<u16, ChannelScan>,
    image_ids: &[u16],
    rig: Option<&calib::Rig>,
    sink: &mut Sink,
) -> (Vec<CameraStream>, Vec<(u32, u32)>, Span) {
    let mut cameras = Vec::new();
    let mut sizes = Vec::new();
    let mut common: Option<Vec<i64>> = None;
    for (k, &id) in image_ids.iter().enumerate() {
        let c = &chans[&id];
        let topic = c.info.as_ref().map(|i| i.topic.clone()).unwrap_or_default();
        let mut st = c.stamps.clone();
        st.sort_unstable();
        st.dedup();
        let mut span = Span::default();
        st.iter().for_each(|&t| span.push(t));
        let calib_size = rig
            .and_then(|r| r.cameras.get(k))
            .map(|c| (c.width, c.height));
        if let (Some(cs), Some(s)) = (calib_size, c.size)
            && cs != s
        {
            sink.error(DatasetError::message(
                file,
                &topic,
                0,
                format!(
                    "image is {}x{}, the calibration of cam{k} says {}x{}",
                    s.0, s.1, cs.0, cs.1
                ),
            ));
        }
        if span.count == 0 {
            sink.error(DatasetError::message(
                file,
                &topic,
                0,
                format!(
                    "none of the {} image messages decodes",
                    c.info.as_ref().map_or(0, |i| i.messages)
                ),
            ));
        }
        let size = calib_size.or(c.size);
        sizes.push(size.unwrap_or((0, 0)));
        cameras.push(CameraStream {
            name: topic,
            frames: span,
            image_size: size,
            observations: None,
        });
        common = Some(match common {
            None => st,
            Some(prev) => prev
                .into_iter()
                .filter(|t| st.binary_search(t).is_ok())
                .collect(),
        });
    }
    let mut frames = Span::default();
    common
        .unwrap_or_default()
        .iter()
        .for_each(|&t| frames.push(t));
    (cameras, sizes, frames)
}

/// Calibration file beside an MCAP recording (Kalibr camchain-imucam, as in a measurement stream).
pub const MCAP_CALIB_FILE: &str = "kalibr_imucam_chain.yaml";
/// Kalibr IMU file beside an MCAP recording (noise densities, rate).
pub const MCAP_IMU_CALIB_FILE: &str = "kalibr_imu_chain.yaml";
/// Ground truth beside an MCAP recording (EuRoC state csv).
pub const MCAP_GROUND_TRUTH_FILE: &str = "state_groundtruth_estimate0/data.csv";

/// The calibration and ground truth next to an MCAP file (the rosbag2 folder holding it):
/// `kalibr_imucam_chain.yaml` (+ `kalibr_imu_chain.yaml`) and
/// `state_groundtruth_estimate0/data.csv`. A recording without them is fine (the calibration
/// then comes from the options); a calibration that does not load is an error unless one was given.
fn sidecars(
    file: &Path,
    have_rig: bool,
    lint: bool,
    sink: &mut Sink,
) -> (Option<calib::Rig>, Vec<PathBuf>, Option<PathBuf>) {
    let dir = file.parent().unwrap_or(Path::new("."));
    let gt = dir.join(MCAP_GROUND_TRUTH_FILE);
    let ground_truth = gt.is_file().then_some(gt);
    if lint && let Some(g) = &ground_truth {
        crate::csv::scan_numeric_rows(g, &[17, 8], sink);
    }
    let imucam = dir.join(MCAP_CALIB_FILE);
    if have_rig || !imucam.is_file() {
        return (None, Vec::new(), ground_truth);
    }
    let imu_yaml = Some(dir.join(MCAP_IMU_CALIB_FILE)).filter(|p| p.is_file());
    let loaded = calib::load_kalibr(&imucam, imu_yaml.as_deref());
    let files = [imucam].into_iter().chain(imu_yaml).collect();
    let (rig, files) = crate::rig_or_report(loaded, files, sink);
    (rig, files, ground_truth)
}

// ---------------------------------------------------------------- streaming

/// How far (in stamp time) the reader waits for late messages before emitting, ns: cameras
/// stamp at exposure and arrive after transport, IMU messages arrive promptly.
const REORDER_WINDOW_NS: i64 = 200_000_000;
/// Most frames held back for reordering or stereo pairing.
const HOLD_FRAMES: usize = 4;
/// Measurements sent per batch at most (a batch also ends after each image frame).
const BATCH: usize = 256;

type Batch = Result<Vec<Measurement>, DatasetError>;

/// The MCAP measurement stream: a worker thread reads, decodes, pairs and reorders; the
/// consumer takes batches (each with at most one image frame) from a bounded channel.
pub(crate) struct McapStream {
    rx: Receiver<Batch>,
    current: std::vec::IntoIter<Measurement>,
    path: PathBuf,
}

impl McapStream {
    pub fn start(plan: McapPlan, faults: Arc<Mutex<FaultLog>>) -> Self {
        let (tx, rx) = bounded(QUEUE_FRAMES);
        let path = plan.path.clone();
        let spawned = std::thread::Builder::new()
            .name("rootvio-mcap-decoder".into())
            .spawn(move || {
                let tx2 = tx.clone();
                if let Err(e) = run_worker(&plan, &faults, tx) {
                    let _ = tx2.send(Err(e));
                }
            });
        if spawned.is_err() {
            let (tx, rx2) = bounded(1);
            let _ = tx.send(Err(DatasetError::Worker { path: path.clone() }));
            return McapStream {
                rx: rx2,
                current: Vec::new().into_iter(),
                path,
            };
        }
        McapStream {
            rx,
            current: Vec::new().into_iter(),
            path,
        }
    }

    pub fn next_item(&mut self) -> Option<Result<Measurement, DatasetError>> {
        loop {
            if let Some(m) = self.current.next() {
                return Some(Ok(m));
            }
            match self.rx.recv() {
                Ok(Ok(batch)) => self.current = batch.into_iter(),
                Ok(Err(e)) => return Some(Err(e)),
                Err(_) => {
                    let _ = &self.path;
                    return None;
                }
            }
        }
    }
}

/// Heap key: stamp, IMU before frames on equal stamps, arrival order.
type Key = Reverse<(i64, u8, u64)>;

struct Emitter {
    tx: Sender<Batch>,
    heap: BinaryHeap<Key>,
    held: HashMap<u64, Measurement>,
    held_frames: usize,
    seq: u64,
    newest: i64,
    last_out: i64,
    batch: Vec<Measurement>,
}

impl Emitter {
    /// Queues a measurement; returns false when the consumer is gone.
    fn push(
        &mut self,
        m: Measurement,
        faults: &Mutex<FaultLog>,
        late: impl FnOnce() -> DatasetError,
    ) -> bool {
        let t = m.t_ns();
        if t < self.last_out {
            lock(faults).record(FaultKind::LateMessage, late());
            return true;
        }
        let is_frame = matches!(m, Measurement::Images(_));
        self.held_frames += is_frame as usize;
        self.heap.push(Reverse((t, is_frame as u8, self.seq)));
        self.held.insert(self.seq, m);
        self.seq += 1;
        self.newest = self.newest.max(t);
        while let Some(&Reverse((t0, _, _))) = self.heap.peek() {
            let due = t0 <= self.newest - REORDER_WINDOW_NS || self.held_frames > HOLD_FRAMES;
            if !due {
                break;
            }
            if !self.pop_one() {
                return false;
            }
        }
        true
    }

    fn pop_one(&mut self) -> bool {
        let Some(Reverse((t, is_frame, seq))) = self.heap.pop() else {
            return true;
        };
        let Some(m) = self.held.remove(&seq) else {
            return true;
        };
        self.last_out = t;
        self.held_frames -= is_frame as usize;
        self.batch.push(m);
        if is_frame == 1 || self.batch.len() >= BATCH {
            return self.tx.send(Ok(std::mem::take(&mut self.batch))).is_ok();
        }
        true
    }

    /// Emits everything held (at the end, or before a fatal error).
    fn flush(&mut self) {
        while !self.heap.is_empty() {
            if !self.pop_one() {
                return;
            }
        }
        if !self.batch.is_empty() {
            let _ = self.tx.send(Ok(std::mem::take(&mut self.batch)));
        }
    }
}

/// The worker thread's loop: reads the messages in file order, decodes and pairs the images,
/// and hands everything time-ordered to the [`Emitter`].
fn run_worker(
    plan: &McapPlan,
    faults: &Mutex<FaultLog>,
    tx: Sender<Batch>,
) -> Result<(), DatasetError> {
    let path = &plan.path;
    let cam_of: HashMap<u16, usize> = plan
        .images
        .iter()
        .enumerate()
        .map(|(k, (id, _))| (*id, k))
        .collect();
    let imu_id = plan.imu.as_ref().map(|(id, _)| *id);
    let mut counts: HashMap<u16, u64> = HashMap::new();
    let mut pairing = Pairing {
        pending: BTreeMap::new(),
        ncam: plan.images.len(),
    };
    let mut last_imu: Option<i64> = None;
    let mut em = Emitter {
        tx,
        heap: BinaryHeap::new(),
        held: HashMap::new(),
        held_frames: 0,
        seq: 0,
        newest: i64::MIN / 2,
        last_out: i64::MIN,
        batch: Vec::new(),
    };
    for msg in open_reader(path)? {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                em.flush();
                return Err(DatasetError::file(path, format!("corrupt MCAP: {e}")));
            }
        };
        let id = msg.channel.id;
        let counter = counts.entry(id).or_insert(0);
        let index = *counter;
        *counter += 1;
        let topic = &msg.channel.topic;
        let at = |m: String| DatasetError::message(path, topic, index, m);
        let go = if Some(id) == imu_id {
            on_imu(&msg.data, &mut last_imu, &mut em, faults, &at)
        } else if let Some(&k) = cam_of.get(&id) {
            match on_image(
                &msg.data,
                k,
                plan.sizes[k],
                &mut pairing,
                &mut em,
                faults,
                &at,
            ) {
                Ok(go) => go,
                Err(e) => {
                    em.flush();
                    return Err(e);
                }
            }
        } else {
            true
        };
        if !go {
            return Ok(());
        }
    }
    for s in pairing.pending.into_keys() {
        lock(faults).record(
            FaultKind::UnpairedFrame,
            DatasetError::file(path, format!("frame {s} has no image in every camera")),
        );
    }
    em.flush();
    Ok(())
}

/// Locates a problem in the current message (topic and index).
type At<'a> = dyn Fn(String) -> DatasetError + 'a;

/// One IMU message: decoded and queued; a duplicated stamp or an undecodable message is a
/// fault. Returns false when the consumer is gone.
fn on_imu(
    data: &[u8],
    last_imu: &mut Option<i64>,
    em: &mut Emitter,
    faults: &Mutex<FaultLog>,
    at: &At<'_>,
) -> bool {
    let s = match decode_imu(data) {
        Ok(s) => s,
        Err(m) => {
            lock(faults).record(FaultKind::UndecodableMessage, at(m));
            return true;
        }
    };
    if *last_imu == Some(s.t_ns) {
        lock(faults).record(
            FaultKind::DuplicateImuStamp,
            at(format!("duplicate IMU stamp {}", s.t_ns)),
        );
        return true;
    }
    *last_imu = Some(s.t_ns);
    let late = || {
        at(format!(
            "IMU stamp {} is older than what was already emitted",
            s.t_ns
        ))
    };
    em.push(Measurement::Imu(s), faults, late)
}

/// Images of the same stamp waiting for the other cameras (at most [`HOLD_FRAMES`] stamps).
struct Pairing {
    /// Stamp → one slot per camera.
    pending: BTreeMap<i64, Vec<Option<GrayImage>>>,
    ncam: usize,
}

/// One image message of camera `k`: decoded (an undecodable one is a fault; one of another
/// size than `want`, unless `(0, 0)`, an error), paired by stamp with the other cameras, and
/// the frame queued when complete. Stamps that can no longer be completed are faults.
/// Returns false when the consumer is gone.
fn on_image(
    data: &[u8],
    k: usize,
    want: (u32, u32),
    pairing: &mut Pairing,
    em: &mut Emitter,
    faults: &Mutex<FaultLog>,
    at: &At<'_>,
) -> Result<bool, DatasetError> {
    let (t, img) = match decode_image(data) {
        Ok(x) => x,
        Err(m) => {
            lock(faults).record(FaultKind::UndecodableMessage, at(m));
            return Ok(true);
        }
    };
    let unpaired = |s: i64| {
        lock(faults).record(
            FaultKind::UnpairedFrame,
            at(format!("frame {s} has no image in every camera")),
        )
    };
    if want != (0, 0) && (img.width, img.height) != want {
        return Err(at(format!(
            "image is {}x{}, expected {}x{} for camera {k}",
            img.width, img.height, want.0, want.1
        )));
    }
    let pending = &mut pairing.pending;
    let slots = pending.entry(t).or_insert_with(|| vec![None; pairing.ncam]);
    slots[k] = Some(img);
    if slots.iter().all(Option::is_some) {
        let images = pending
            .remove(&t)
            .unwrap_or_default()
            .into_iter()
            .flatten()
            .collect();
        // stamps older than a completed frame will not be completed any more
        let stale: Vec<i64> = pending.range(..t).map(|(&s, _)| s).collect();
        for s in stale {
            pending.remove(&s);
            unpaired(s);
        }
        let late = || {
            at(format!(
                "frame stamp {t} is older than what was already emitted"
            ))
        };
        return Ok(em.push(
            Measurement::Images(ImageFrame { t_ns: t, images }),
            faults,
            late,
        ));
    }
    if pending.len() > HOLD_FRAMES
        && let Some((s, _)) = pending.pop_first()
    {
        unpaired(s);
    }
    Ok(true)
}

// ---------------------------------------------------------------- writer

const IMAGE_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n";
const IMU_MSG: &str = "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n";
const HEADER_MSG: &str = "================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const VEC_QUAT_MSG: &str = "================================================================================\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n================================================================================\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";

/// Writes ROS 2 (ros2msg schemas, CDR messages) camera and IMU topics to an MCAP file, as
/// `ros2 bag record -s mcap` would; used to make test recordings and by the simulator.
pub struct Ros2McapWriter {
    w: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    seq: HashMap<u16, u32>,
    /// `header.frame_id` per channel.
    frame_ids: HashMap<u16, String>,
    /// Channel id, topic, schema name, message encoding (for `metadata.yaml`).
    channels: Vec<(u16, String, String, String)>,
    /// First and last log time written.
    log_span: Option<(u64, u64)>,
}

/// The QoS profile `ros2 bag record` stores with each topic (`keep_last` 10, reliable, volatile,
/// no deadline / lifespan), as in the channel metadata of a rosbag2 MCAP.
const OFFERED_QOS: &str = "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";

impl Ros2McapWriter {
    /// Creates the file.
    pub fn create(path: &Path) -> Result<Self, DatasetError> {
        let f = File::create(path).map_err(|e| DatasetError::io(path, e))?;
        let w = mcap::WriteOptions::new()
            .profile("ros2")
            .create(BufWriter::new(f))
            .map_err(|e| DatasetError::file(path, e.to_string()))?;
        Ok(Ros2McapWriter {
            w,
            path: path.to_path_buf(),
            seq: HashMap::new(),
            frame_ids: HashMap::new(),
            channels: Vec::new(),
            log_span: None,
        })
    }

    fn err(&self, e: impl std::fmt::Display) -> DatasetError {
        DatasetError::file(&self.path, e.to_string())
    }

    /// Adds a channel with any schema / encodings (for odd cases); returns its id.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema: &str,
        schema_encoding: &str,
        message_encoding: &str,
        schema_text: &str,
    ) -> Result<u16, DatasetError> {
        let sid = self
            .w
            .add_schema(schema, schema_encoding, schema_text.as_bytes())
            .map_err(|e| self.err(e))?;
        let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), OFFERED_QOS.into())]);
        let id = self
            .w
            .add_channel(sid, topic, message_encoding, &metadata)
            .map_err(|e| self.err(e))?;
        self.channels.push((
            id,
            topic.to_string(),
            schema.to_string(),
            message_encoding.to_string(),
        ));
        Ok(id)
    }

    /// Adds a `sensor_msgs/msg/Image` topic (its messages get `header.frame_id` `cam`).
    pub fn add_image_topic(&mut self, topic: &str) -> Result<u16, DatasetError> {
        let text = format!("{IMAGE_MSG}{HEADER_MSG}");
        self.add_channel(topic, IMAGE_SCHEMA, "ros2msg", "cdr", &text)
    }

    /// Adds a `sensor_msgs/msg/Imu` topic (its messages get `header.frame_id` `imu`).
    pub fn add_imu_topic(&mut self, topic: &str) -> Result<u16, DatasetError> {
        let text = format!("{IMU_MSG}{HEADER_MSG}{VEC_QUAT_MSG}");
        self.add_channel(topic, IMU_SCHEMA, "ros2msg", "cdr", &text)
    }

    /// Sets the `header.frame_id` of a channel's messages (`cam0`, `imu0`, …).
    pub fn set_frame_id(&mut self, channel: u16, frame_id: &str) {
        self.frame_ids.insert(channel, frame_id.to_string());
    }

    fn frame_id(&self, channel: u16, default: &str) -> CdrString {
        CdrString(
            self.frame_ids
                .get(&channel)
                .map_or(default, String::as_str)
                .to_string(),
        )
    }

    /// Writes raw message bytes at a log time.
    pub fn write_raw(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let seq = self.seq.entry(channel).or_insert(0);
        *seq += 1;
        self.log_span = Some(match self.log_span {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.w
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))
    }

    /// Writes an image message stamped `t_ns` (8-bit as `mono8`, 16-bit as little-endian `mono16`).
    pub fn write_image(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        t_ns: i64,
        img: &GrayImage,
    ) -> Result<(), DatasetError> {
        let (encoding, step, data) = match &img.pixels {
            Pixels::U8(d) => ("mono8", img.width, d.clone()),
            Pixels::U16(d) => (
                "mono16",
                2 * img.width,
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
        };
        let frame_id = self.frame_id(channel, "cam");
        let bytes = encode_image(t_ns, frame_id, img.width, img.height, encoding, step, data)
            .map_err(|e| self.err(e))?;
        self.write_raw(channel, log_time_ns, &bytes)
    }

    /// Writes an image message with explicit fields (any encoding, any data length).
    #[allow(clippy::too_many_arguments)]
    pub fn write_image_raw(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        t_ns: i64,
        width: u32,
        height: u32,
        encoding: &str,
        step: u32,
        data: Vec<u8>,
    ) -> Result<(), DatasetError> {
        let frame_id = self.frame_id(channel, "cam");
        let bytes = encode_image(t_ns, frame_id, width, height, encoding, step, data)
            .map_err(|e| self.err(e))?;
        self.write_raw(channel, log_time_ns, &bytes)
    }

    /// Writes an IMU message stamped with the sample's time.
    pub fn write_imu(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        s: &ImuSample,
    ) -> Result<(), DatasetError> {
        let m = RosImu {
            header: Header {
                stamp: Time::from_ns(s.t_ns),
                frame_id: self.frame_id(channel, "imu"),
            },
            orientation: Quat {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
            orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            angular_velocity: Vec3 {
                x: s.gyro.x,
                y: s.gyro.y,
                z: s.gyro.z,
            },
            angular_velocity_covariance: [0.0; 9],
            linear_acceleration: Vec3 {
                x: s.accel.x,
                y: s.accel.y,
                z: s.accel.z,
            },
            linear_acceleration_covariance: [0.0; 9],
        };
        let bytes =
            cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).map_err(|e| self.err(e))?;
        self.write_raw(channel, log_time_ns, &bytes)
    }

    /// Messages written so far on a channel.
    pub fn message_count(&self, channel: u16) -> u64 {
        self.seq.get(&channel).map_or(0, |&n| n as u64)
    }

    /// Writes the `metadata.yaml` that `ros2 bag record` puts next to the `.mcap` of a rosbag2
    /// folder (what `ros2 bag info` / `ros2 bag play` read), describing what was written so far.
    pub fn write_rosbag2_metadata(&self, path: &Path) -> Result<(), DatasetError> {
        use std::fmt::Write as _;
        let file = self
            .path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (t0, t1) = self.log_span.unwrap_or((0, 0));
        let total: u64 = self.channels.iter().map(|c| self.message_count(c.0)).sum();
        let mut y = String::from(
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n",
        );
        let _ = write!(
            y,
            "  duration:\n    nanoseconds: {d}\n  starting_time:\n    nanoseconds_since_epoch: {t0}\n  message_count: {total}\n  topics_with_message_count:\n",
            d = t1 - t0
        );
        for (id, topic, schema, enc) in &self.channels {
            let qos = OFFERED_QOS.replace('\n', "\\n");
            let _ = write!(
                y,
                "    - topic_metadata:\n        name: {topic}\n        type: {schema}\n        serialization_format: {enc}\n        offered_qos_profiles: \"{qos}\"\n      message_count: {}\n",
                self.message_count(*id)
            );
        }
        let _ = write!(
            y,
            "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {file}\n  files:\n    - path: {file}\n      starting_time:\n        nanoseconds_since_epoch: {t0}\n      duration:\n        nanoseconds: {d}\n      message_count: {total}\n",
            d = t1 - t0
        );
        std::fs::write(path, y).map_err(|e| DatasetError::io(path, e))
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<(), DatasetError> {
        self.w
            .finish()
            .map_err(|e| DatasetError::file(&self.path, e.to_string()))?;
        Ok(())
    }
}

fn encode_image(
    t_ns: i64,
    frame_id: CdrString,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: Vec<u8>,
) -> Result<Vec<u8>, cdr::Error> {
    let m = RosImage {
        header: Header {
            stamp: Time::from_ns(t_ns),
            frame_id,
        },
        height,
        width,
        encoding: CdrString(encoding.into()),
        is_bigendian: 0,
        step,
        data,
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite)
}
