//! `rootvio run --mcap-out`: the Foxglove recording read back with the mcap crate (channels,
//! schemas, message counts) and its messages decoded with prost.

use foxglove::schemas::{CompressedImage, ImageAnnotations, PointCloud, PoseInFrame, PosesInFrame};
use prost::Message;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{ok, rootvio};

/// Per topic: schema name, schema encoding, message encoding, message count (summary).
type Channels = BTreeMap<String, (String, String, String, u64)>;

fn channels(buf: &[u8]) -> Channels {
    let s = mcap::Summary::read(buf)
        .expect("a valid MCAP")
        .expect("a summary section");
    let stats = s.stats.expect("statistics");
    s.channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("every channel has a schema");
            let n = stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0);
            (
                c.topic.clone(),
                (
                    schema.name.clone(),
                    schema.encoding.clone(),
                    c.message_encoding.clone(),
                    n,
                ),
            )
        })
        .collect()
}

/// The messages of `topic` in file order, decoded.
fn messages<T: Message + Default>(buf: &[u8], topic: &str) -> Vec<(u64, T)> {
    mcap::MessageStream::new(buf)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| (m.log_time, T::decode(&m.data[..]).unwrap()))
        .collect()
}

fn run_with_mcap(
    ds: &Path,
    dir: &Path,
    name: &str,
    backend: &str,
) -> (Vec<u8>, trajectory::Trajectory) {
    let (mcap, traj) = (
        dir.join(format!("{name}.mcap")),
        dir.join(format!("{name}.tum")),
    );
    let o = rootvio(&[
        "run",
        "--dataset",
        ds.to_str().unwrap(),
        "--backend",
        backend,
        "--mcap-out",
        mcap.to_str().unwrap(),
        "--out-traj",
        traj.to_str().unwrap(),
        "--quiet",
    ]);
    ok(&o, name);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("Foxglove recording written to"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
    (
        std::fs::read(&mcap).unwrap(),
        trajectory::read_tum(&traj).unwrap(),
    )
}

/// The topics every run has, with their schemas, and their counts against the estimates and the
/// ground truth; the poses decode to the `--out-traj` estimates.
fn check_common(
    c: &Channels,
    buf: &[u8],
    est: &trajectory::Trajectory,
    gt_poses: usize,
    cams: u64,
    min_landmarks: f64,
) {
    let n = est.poses.len() as u64;
    assert!(n > 20, "{n} estimates");
    let want = [
        ("/estimate/pose", "foxglove.PoseInFrame", n),
        ("/estimate/path", "foxglove.PosesInFrame", 1),
        ("/tf", "foxglove.FrameTransform", n + cams),
        ("/landmarks", "foxglove.PointCloud", n),
        (
            "/ground_truth/pose",
            "foxglove.PoseInFrame",
            gt_poses as u64,
        ),
        ("/ground_truth/path", "foxglove.PosesInFrame", 1),
    ];
    for (topic, schema, count) in want {
        let (s, se, me, k) = c
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic} in {c:?}"));
        assert_eq!(
            (s.as_str(), se.as_str(), me.as_str(), *k),
            (schema, "protobuf", "protobuf", count),
            "{topic}"
        );
    }
    // the poses are the estimates, in order and at their times
    let poses = messages::<PoseInFrame>(buf, "/estimate/pose");
    assert_eq!(poses.len(), est.poses.len());
    for ((t, m), e) in poses.iter().zip(&est.poses) {
        assert_eq!(*t as i64, e.t_ns);
        assert_eq!(m.frame_id, "world");
        let p = m.pose.as_ref().unwrap().position.as_ref().unwrap();
        let d = (nalgebra::Vector3::new(p.x, p.y, p.z) - e.pose.t).norm();
        assert!(d < 1e-5, "pose at {t}: {d} m from --out-traj");
    }
    let path = messages::<PosesInFrame>(buf, "/estimate/path");
    assert_eq!(path[0].1.poses.len(), est.poses.len());
    assert_eq!(path[0].0 as i64, est.poses[0].t_ns);
    // the landmarks (the smoother's window, the filter's SLAM features), near the trajectory
    let clouds = messages::<PointCloud>(buf, "/landmarks");
    let sizes: Vec<usize> = clouds.iter().map(|(_, m)| m.data.len() / 12).collect();
    let mean = sizes.iter().sum::<usize>() as f64 / sizes.len() as f64;
    assert!(mean > min_landmarks, "landmarks per frame {sizes:?}");
    let (_, last) = clouds.last().unwrap();
    assert_eq!(last.point_stride, 12);
    let origin = est.poses.last().unwrap().pose.t;
    for p in last.data.chunks_exact(12) {
        let f = |k: usize| f32::from_le_bytes(p[k..k + 4].try_into().unwrap()) as f64;
        let d = (nalgebra::Vector3::new(f(0), f(4), f(8)) - origin).norm();
        assert!(
            d.is_finite() && d < 50.0,
            "a landmark {d} m from the last pose"
        );
    }
    // ground truth near the estimate (aligned into its frame)
    let gt = messages::<PoseInFrame>(buf, "/ground_truth/pose");
    let near = gt
        .iter()
        .min_by_key(|(t, _)| (*t as i64 - est.poses[n as usize / 2].t_ns).abs())
        .unwrap();
    let p = near.1.pose.as_ref().unwrap().position.as_ref().unwrap();
    let d = (nalgebra::Vector3::new(p.x, p.y, p.z) - est.poses[n as usize / 2].pose.t).norm();
    assert!(d < 0.2, "ground truth {d} m from the estimate");
}

/// A rendered stereo EuRoC sequence (smoother): poses, landmarks, ground truth, and per frame
/// and camera an image and its feature annotations; a measurement stream (filter): the same
/// without the image channels.
/// Decodes every message with Foxglove's own Python reader (`mcap` and
/// `mcap-protobuf-support`, which build the protobuf classes from the descriptor sets the file
/// carries, as Foxglove does when it opens one) and prints `topic count schema` per channel.
const PY_READER: &str = r#"
import sys, collections
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
n = collections.Counter(); names = {}
with open(sys.argv[1], "rb") as f:
    for schema, channel, _, proto in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        assert type(proto).DESCRIPTOR.full_name == schema.name, (schema.name, type(proto))
        n[channel.topic] += 1; names[channel.topic] = schema.name
for t in sorted(n): print(t, n[t], names[t])
"#;

/// An independent reader agrees with ours: every message decodes and the counts per topic
/// match. Required when `ROOTVIO_REQUIRE_PYMCAP=1` (`.ci/run` installs the packages), skipped
/// with a note when they are missing otherwise.
fn python_reader_decodes(path: &Path, c: &Channels) {
    let have = Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("ROOTVIO_REQUIRE_PYMCAP").is_none(),
            "ROOTVIO_REQUIRE_PYMCAP is set but python3 cannot import mcap and mcap_protobuf"
        );
        eprintln!("skipped: python3 mcap / mcap-protobuf-support not installed");
        return;
    }
    let o = Command::new("python3")
        .args(["-c", PY_READER, path.to_str().unwrap()])
        .output()
        .unwrap();
    ok(&o, "python mcap reader");
    let got: BTreeMap<String, (u64, String)> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f[0].to_string(), (f[1].parse().unwrap(), f[2].to_string()))
        })
        .collect();
    let want: BTreeMap<String, (u64, String)> = c
        .iter()
        .map(|(t, (s, _, _, n))| (t.clone(), (*n, s.clone())))
        .collect();
    assert_eq!(got, want, "python mcap reader vs the summary");
}

#[test]
fn mcap_out_holds_foxglove_channels() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("euroc");
    let o = rootvio(&[
        "simulate",
        "--out",
        ds.to_str().unwrap(),
        "--format",
        "euroc",
        "--duration",
        "3",
        "--quiet",
    ]);
    ok(&o, "simulate euroc");
    let (buf, est) = run_with_mcap(&ds, d.path(), "euroc", "smoother");
    let c = channels(&buf);
    python_reader_decodes(&d.path().join("euroc.mcap"), &c);
    let gt = trajectory::read_euroc(&ds.join("mav0/state_groundtruth_estimate0/data.csv")).unwrap();
    check_common(&c, &buf, &est, gt.poses.len(), 2, 100.0);
    let frames = std::fs::read_to_string(ds.join("mav0/cam0/data.csv"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count() as u64;
    assert!(frames >= 55, "{frames} frames");
    for cam in 0..2 {
        for (topic, schema) in [
            (format!("/cam{cam}/image"), "foxglove.CompressedImage"),
            (format!("/cam{cam}/features"), "foxglove.ImageAnnotations"),
        ] {
            let (s, se, me, k) = &c[&topic];
            assert_eq!(
                (s.as_str(), se.as_str(), me.as_str(), *k),
                (schema, "protobuf", "protobuf", frames),
                "{topic}"
            );
        }
    }
    assert_eq!(c.len(), 10, "{c:?}");
    // the images: the dataset's pixels (PNG)
    let (t, img) = &messages::<CompressedImage>(&buf, "/cam0/image")[10];
    assert_eq!(
        (img.format.as_str(), img.frame_id.as_str()),
        ("png", "cam0")
    );
    let pixels = |r: &mut dyn std::io::Read| {
        let mut b = Vec::new();
        r.read_to_end(&mut b).unwrap();
        let mut rd = png::Decoder::new(std::io::Cursor::new(b))
            .read_info()
            .unwrap();
        let mut px = vec![0u8; rd.output_buffer_size().unwrap()];
        let f = rd.next_frame(&mut px).unwrap();
        assert_eq!((f.width, f.height), (752, 480));
        px
    };
    let src = ds.join(format!("mav0/cam0/data/{t}.png"));
    assert_eq!(
        pixels(&mut &img.data[..]),
        pixels(&mut std::fs::File::open(&src).unwrap()),
        "{}",
        src.display()
    );
    // the annotations: the features (most tracked from the previous frame) and their motion
    let anns = messages::<ImageAnnotations>(&buf, "/cam0/features");
    let (ta, a) = &anns[10];
    assert_eq!(ta, t);
    let (pts, lines) = (&a.points[0], &a.points[1]);
    assert!(pts.points.len() > 50, "{} features", pts.points.len());
    assert_eq!(pts.outline_colors.len(), pts.points.len());
    assert!(
        lines.points.len() > pts.points.len(),
        "{} line ends",
        lines.points.len()
    );
    assert!(
        pts.points
            .iter()
            .all(|p| (0.0..752.0).contains(&p.x) && (0.0..480.0).contains(&p.y))
    );

    // a measurement stream: features without images
    let ds = d.path().join("stream");
    let o = rootvio(&[
        "simulate",
        "--out",
        ds.to_str().unwrap(),
        "--format",
        "stream",
        "--duration",
        "4",
        "--quiet",
    ]);
    ok(&o, "simulate stream");
    let (buf, est) = run_with_mcap(&ds, d.path(), "stream", "filter");
    let c = channels(&buf);
    let gt = trajectory::read_euroc(&ds.join("state_groundtruth_estimate0/data.csv"))
        .or_else(|_| trajectory::read_euroc(&ds.join("mav0/state_groundtruth_estimate0/data.csv")))
        .unwrap();
    check_common(&c, &buf, &est, gt.poses.len(), 2, 10.0);
    assert_eq!(c.len(), 6, "no image channels: {:?}", c.keys());

    // a later output failing (the smoother has no --out-cov) does not lose the recording
    let rec = d.path().join("cov.mcap");
    let o = rootvio(&[
        "run",
        "--dataset",
        ds.to_str().unwrap(),
        "--mcap-out",
        rec.to_str().unwrap(),
        "--out-cov",
        d.path().join("cov.txt").to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--out-cov"));
    let c = channels(&std::fs::read(&rec).unwrap());
    assert!(c["/estimate/pose"].3 > 20, "{c:?}");
}
