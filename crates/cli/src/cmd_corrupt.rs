//! `rootvio corrupt` (hidden): copies a simulated measurement stream or EuRoC folder and
//! injects one fault at a given time, with a seed, to test how a run survives it (issue 16):
//! IMU gaps, dropped and duplicated camera frames, a frozen camera, all features lost, a clock
//! jumping backwards, gross feature outliers, a burst of NaN IMU samples.
//!
//! Files are hard-linked into the copy when possible (images are large); every file the fault
//! changes is written anew (unlinked first), so the original is never touched.

use crate::CliError;
use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};

/// The kinds of faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FaultName {
    /// Remove the IMU rows of `--duration` seconds (default 0.5).
    ImuGap,
    /// Remove `--count` consecutive camera frames (default 5), in every camera.
    DropFrames,
    /// List `--count` consecutive camera frames (default 3) twice (same stamp).
    DupFrames,
    /// Repeat the last frame before the fault for `--duration` seconds (default 2): the same
    /// features (stream) or the same image files (EuRoC) under the later stamps.
    FreezeCamera,
    /// No features for `--duration` seconds (default 2): the feature rows removed (stream),
    /// black images (EuRoC).
    LoseFeatures,
    /// A clock jump: the rows (IMU and cameras) of `--duration` seconds (default 0.2) stamped
    /// `--jump` seconds (default 0.5) earlier.
    TimeBackwards,
    /// Gross outliers: `--fraction` (default 0.05) of the feature observations after the
    /// fault time moved by 20–100 px (streams only).
    Outliers,
    /// NaN in every value of `--count` consecutive IMU rows (default 40).
    NanImu,
}

impl FaultName {
    /// Every kind, in declaration order.
    pub const ALL: [FaultName; 8] = [
        FaultName::ImuGap,
        FaultName::DropFrames,
        FaultName::DupFrames,
        FaultName::FreezeCamera,
        FaultName::LoseFeatures,
        FaultName::TimeBackwards,
        FaultName::Outliers,
        FaultName::NanImu,
    ];

    /// The command-line name (`imu-gap`, …).
    pub fn key(self) -> &'static str {
        match self {
            FaultName::ImuGap => "imu-gap",
            FaultName::DropFrames => "drop-frames",
            FaultName::DupFrames => "dup-frames",
            FaultName::FreezeCamera => "freeze-camera",
            FaultName::LoseFeatures => "lose-features",
            FaultName::TimeBackwards => "time-backwards",
            FaultName::Outliers => "outliers",
            FaultName::NanImu => "nan-imu",
        }
    }
}

/// One fault with its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultSpec {
    /// What.
    pub kind: FaultName,
    /// When, seconds after the first measurement.
    pub at_s: f64,
    /// How long, seconds (gap, freeze, lost features, clock jump block).
    pub duration_s: f64,
    /// How many (frames, NaN rows).
    pub count: usize,
    /// Share of the observations (outliers).
    pub fraction: f64,
    /// How far back the clock jumps, seconds.
    pub jump_s: f64,
    /// Random seed (which observations become outliers, their offsets).
    pub seed: u64,
}

impl FaultSpec {
    /// `kind` at `at_s` with its default parameters.
    pub fn new(kind: FaultName, at_s: f64, seed: u64) -> Self {
        let (duration_s, count) = match kind {
            FaultName::ImuGap => (0.5, 0),
            FaultName::DropFrames => (0.0, 5),
            FaultName::DupFrames => (0.0, 3),
            FaultName::FreezeCamera | FaultName::LoseFeatures => (2.0, 0),
            FaultName::TimeBackwards => (0.2, 0),
            FaultName::Outliers => (0.0, 0),
            FaultName::NanImu => (0.0, 40),
        };
        FaultSpec {
            kind,
            at_s,
            duration_s,
            count,
            fraction: 0.05,
            jump_s: 0.5,
            seed,
        }
    }
}

/// What the injection did.
#[derive(Clone, Debug, PartialEq)]
pub struct Injected {
    /// The fault's time window, ns (absolute stamps, before any restamping).
    pub t_start_ns: i64,
    /// End of the window, ns (the start for instantaneous faults plus the frames concerned).
    pub t_end_ns: i64,
    /// Rows (IMU rows, feature observations, camera index rows) or images changed, removed or
    /// added.
    pub changed: usize,
    /// One line for people.
    pub summary: String,
}

#[derive(Args, Debug)]
pub struct CorruptArgs {
    /// The dataset to copy: a measurement stream (`cam0/features.csv`) or an EuRoC folder.
    pub input: PathBuf,
    /// The corrupted copy (must not exist).
    pub output: PathBuf,
    /// What to inject.
    #[arg(long, value_enum)]
    pub fault: FaultName,
    /// When, seconds after the first measurement.
    #[arg(long, default_value_t = 8.0)]
    pub at: f64,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the fault, seconds (imu-gap, freeze-camera, lose-features, time-backwards).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Frames (drop-frames, dup-frames) or IMU rows (nan-imu).
    #[arg(long)]
    pub count: Option<usize>,
    /// Share of the observations made outliers.
    #[arg(long)]
    pub fraction: Option<f64>,
    /// How far back the clock jumps, seconds (time-backwards).
    #[arg(long)]
    pub jump: Option<f64>,
}

pub fn execute(a: CorruptArgs) -> Result<(), CliError> {
    let mut spec = FaultSpec::new(a.fault, a.at, a.seed);
    if let Some(d) = a.duration {
        spec.duration_s = d;
    }
    if let Some(c) = a.count {
        spec.count = c;
    }
    if let Some(f) = a.fraction {
        spec.fraction = f;
    }
    if let Some(j) = a.jump {
        spec.jump_s = j;
    }
    let r = corrupt(&a.input, &a.output, &spec)?;
    outln!("{}", r.summary);
    Ok(())
}

/// The layout of the dataset to corrupt.
struct Layout {
    imu: Option<PathBuf>,
    /// Per camera: its csv (features or image index) and, for EuRoC, its image folder.
    cams: Vec<(PathBuf, Option<PathBuf>)>,
    /// Kalibr calibration (stream), for the image size.
    calib: Option<PathBuf>,
}

impl Layout {
    fn find(root: &Path) -> Result<Layout, CliError> {
        let mav0 = root.join("mav0");
        let (base, images) = if mav0.join("cam0/data.csv").is_file() {
            (mav0, true)
        } else if root.join("cam0/features.csv").is_file() {
            (root.to_path_buf(), false)
        } else {
            return Err(CliError::Msg(format!(
                "{}: neither a measurement stream (cam0/features.csv) nor an EuRoC folder \
                 (mav0/cam0/data.csv)",
                root.display()
            )));
        };
        let mut cams = Vec::new();
        for k in 0.. {
            let d = base.join(format!("cam{k}"));
            let csv = d.join(if images { "data.csv" } else { "features.csv" });
            if !csv.is_file() {
                break;
            }
            cams.push((csv, images.then(|| d.join("data"))));
        }
        let imu = Some(base.join("imu0/data.csv")).filter(|p| p.is_file());
        let calib = Some(root.join("kalibr_imucam_chain.yaml")).filter(|p| p.is_file());
        Ok(Layout { imu, cams, calib })
    }

    fn images(&self) -> bool {
        self.cams.first().is_some_and(|c| c.1.is_some())
    }
}

/// A csv in memory: lines, with the stamp of data lines (first field an integer).
struct Csv {
    lines: Vec<(Option<i64>, String)>,
}

impl Csv {
    fn read(p: &Path) -> Result<Csv, CliError> {
        let text = std::fs::read_to_string(p)
            .map_err(|e| CliError::Msg(format!("{}: {e}", p.display())))?;
        Ok(Csv {
            lines: text
                .lines()
                .map(|l| {
                    let t = l.split(',').next().and_then(|f| f.trim().parse().ok());
                    (t, l.to_string())
                })
                .collect(),
        })
    }

    fn write(&self, p: &Path) -> Result<(), CliError> {
        let mut text = String::new();
        for (_, l) in &self.lines {
            text.push_str(l);
            text.push('\n');
        }
        replace_file(p, text.as_bytes())
    }

    fn first_stamp(&self) -> Option<i64> {
        self.lines.iter().find_map(|l| l.0)
    }

    /// The distinct stamps, in file order.
    fn stamps(&self) -> Vec<i64> {
        let mut v: Vec<i64> = Vec::new();
        for t in self.lines.iter().filter_map(|l| l.0) {
            if v.last() != Some(&t) {
                v.push(t);
            }
        }
        v
    }
}

/// Writes `p` anew (a hard link to the original is removed first, not written through).
fn replace_file(p: &Path, bytes: &[u8]) -> Result<(), CliError> {
    let _ = std::fs::remove_file(p);
    std::fs::write(p, bytes).map_err(|e| CliError::Msg(format!("{}: {e}", p.display())))
}

/// Copies `from` into `to` (hard links where possible).
fn copy_tree(from: &Path, to: &Path) -> Result<(), CliError> {
    let err = |p: &Path, e: std::io::Error| CliError::Msg(format!("{}: {e}", p.display()));
    std::fs::create_dir_all(to).map_err(|e| err(to, e))?;
    for e in std::fs::read_dir(from).map_err(|e| err(from, e))? {
        let e = e.map_err(|e| err(from, e))?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type().map_err(|e| err(&src, e))?.is_dir() {
            copy_tree(&src, &dst)?;
        } else if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst).map_err(|e| err(&src, e))?;
        }
    }
    Ok(())
}

/// SplitMix64: a small seeded generator (no dependency).
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The image size from a Kalibr camchain's first `resolution: [w, h]`.
fn kalibr_resolution(p: &Path) -> Option<(f64, f64)> {
    let text = std::fs::read_to_string(p).ok()?;
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("resolution:"))?;
    let inner = line.split('[').nth(1)?.split(']').next()?;
    let mut it = inner.split(',').map(|v| v.trim().parse::<f64>().ok());
    Some((it.next()??, it.next()??))
}

/// Width and height from a PNG header.
fn png_size(p: &Path) -> Result<(usize, usize), CliError> {
    let b = std::fs::read(p).map_err(|e| CliError::Msg(format!("{}: {e}", p.display())))?;
    if b.len() < 24 || &b[12..16] != b"IHDR" {
        return Err(CliError::Msg(format!("{}: not a PNG", p.display())));
    }
    let be = |k: usize| u32::from_be_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]) as usize;
    Ok((be(16), be(20)))
}

/// The image file of an EuRoC index line `stamp,name`.
fn image_of(dir: &Path, line: &str) -> PathBuf {
    dir.join(line.split(',').nth(1).unwrap_or("").trim())
}

/// Copies `input` to `output` and injects `spec`. `output` must not exist.
pub fn corrupt(input: &Path, output: &Path, spec: &FaultSpec) -> Result<Injected, CliError> {
    if output.exists() {
        return Err(CliError::Msg(format!(
            "{}: exists already (the corrupted copy goes to a new folder)",
            output.display()
        )));
    }
    Layout::find(input)?;
    copy_tree(input, output)?;
    let lay = Layout::find(output)?;
    let mut imu = lay.imu.as_deref().map(Csv::read).transpose()?;
    let mut cams: Vec<Csv> = lay
        .cams
        .iter()
        .map(|(p, _)| Csv::read(p))
        .collect::<Result<_, _>>()?;
    let t0 = imu
        .as_ref()
        .and_then(Csv::first_stamp)
        .into_iter()
        .chain(cams.iter().filter_map(Csv::first_stamp))
        .min()
        .ok_or_else(|| CliError::Msg(format!("{}: no data rows", input.display())))?;
    let at = t0 + (spec.at_s * 1e9).round() as i64;
    let dur = (spec.duration_s * 1e9).round() as i64;
    let in_window = |t: i64| t >= at && t < at + dur;
    let frames = cams.first().map(Csv::stamps).unwrap_or_default();
    // the frames at or after the fault time, the first `n` of them
    let from_at = |n: usize| -> Vec<i64> {
        frames
            .iter()
            .copied()
            .filter(|&t| t >= at)
            .take(n)
            .collect()
    };
    let need_imu = || {
        CliError::Msg(format!(
            "{}: {} needs an IMU (imu0/data.csv)",
            input.display(),
            spec.kind.key()
        ))
    };
    let mut changed = 0usize;
    let mut t_end = at + dur;
    let what: String;
    match spec.kind {
        FaultName::ImuGap => {
            let imu = imu.as_mut().ok_or_else(need_imu)?;
            let n = imu.lines.len();
            imu.lines.retain(|l| !l.0.is_some_and(in_window));
            changed = n - imu.lines.len();
            what = format!("{:.3} s IMU gap, {changed} rows removed", spec.duration_s);
        }
        FaultName::NanImu => {
            let imu = imu.as_mut().ok_or_else(need_imu)?;
            for l in imu
                .lines
                .iter_mut()
                .filter(|l| l.0.is_some_and(|t| t >= at))
            {
                if changed == spec.count {
                    break;
                }
                let t = l.0.unwrap_or(at);
                l.1 = format!("{t},nan,nan,nan,nan,nan,nan");
                changed += 1;
                t_end = t;
            }
            what = format!("{changed} IMU rows set to NaN");
        }
        FaultName::DropFrames => {
            let drop = from_at(spec.count);
            for c in &mut cams {
                let n = c.lines.len();
                c.lines.retain(|l| !l.0.is_some_and(|t| drop.contains(&t)));
                changed += n - c.lines.len();
            }
            t_end = drop.last().copied().unwrap_or(at);
            what = format!("{} frames removed ({changed} rows)", drop.len());
        }
        FaultName::DupFrames => {
            let dup = from_at(spec.count);
            for c in &mut cams {
                let mut out = Vec::with_capacity(c.lines.len());
                let mut i = 0;
                while i < c.lines.len() {
                    // one frame: the consecutive rows with its stamp
                    let t = c.lines[i].0;
                    let mut j = i + 1;
                    while t.is_some() && j < c.lines.len() && c.lines[j].0 == t {
                        j += 1;
                    }
                    out.extend_from_slice(&c.lines[i..j]);
                    if t.is_some_and(|t| dup.contains(&t)) {
                        out.extend_from_slice(&c.lines[i..j]);
                        changed += j - i;
                    }
                    i = j;
                }
                c.lines = out;
            }
            t_end = dup.last().copied().unwrap_or(at);
            what = format!("{} frames listed twice ({changed} rows added)", dup.len());
        }
        FaultName::FreezeCamera => {
            let last = frames.iter().copied().rfind(|&t| t < at).ok_or_else(|| {
                CliError::Msg("freeze-camera: no frame before the fault time".into())
            })?;
            for (c, (_, dir)) in cams.iter_mut().zip(&lay.cams) {
                match dir {
                    Some(dir) => {
                        let src = c
                            .lines
                            .iter()
                            .find(|l| l.0 == Some(last))
                            .map(|l| image_of(dir, &l.1))
                            .ok_or_else(|| {
                                CliError::Msg("freeze-camera: frame not found".into())
                            })?;
                        let bytes = std::fs::read(&src)
                            .map_err(|e| CliError::Msg(format!("{}: {e}", src.display())))?;
                        for l in c.lines.iter().filter(|l| l.0.is_some_and(in_window)) {
                            replace_file(&image_of(dir, &l.1), &bytes)?;
                            changed += 1;
                        }
                    }
                    None => {
                        let rows: Vec<String> = c
                            .lines
                            .iter()
                            .filter(|l| l.0 == Some(last))
                            .map(|l| l.1.split_once(',').map_or("", |x| x.1).to_string())
                            .collect();
                        let mut out = Vec::with_capacity(c.lines.len());
                        let mut done: Option<i64> = None;
                        for l in c.lines.drain(..) {
                            match l.0 {
                                Some(t) if in_window(t) => {
                                    if done != Some(t) {
                                        done = Some(t);
                                        for r in &rows {
                                            out.push((Some(t), format!("{t},{r}")));
                                            changed += 1;
                                        }
                                    }
                                }
                                _ => out.push(l),
                            }
                        }
                        c.lines = out;
                    }
                }
            }
            what = format!(
                "camera frozen for {:.3} s on frame {last} ({changed} rows or images)",
                spec.duration_s
            );
        }
        FaultName::LoseFeatures => {
            for (c, (_, dir)) in cams.iter_mut().zip(&lay.cams) {
                match dir {
                    Some(dir) => {
                        for l in c.lines.iter().filter(|l| l.0.is_some_and(in_window)) {
                            let f = image_of(dir, &l.1);
                            let (w, h) = png_size(&f)?;
                            let png = sim::render::encode_png(w, h, &vec![0u8; w * h])
                                .map_err(CliError::msg)?;
                            replace_file(&f, &png)?;
                            changed += 1;
                        }
                    }
                    None => {
                        let n = c.lines.len();
                        c.lines.retain(|l| !l.0.is_some_and(in_window));
                        changed += n - c.lines.len();
                    }
                }
            }
            what = if lay.images() {
                format!("{changed} black images over {:.3} s", spec.duration_s)
            } else {
                format!(
                    "all features removed for {:.3} s ({changed} rows)",
                    spec.duration_s
                )
            };
        }
        FaultName::TimeBackwards => {
            let jump = (spec.jump_s * 1e9).round() as i64;
            for c in imu.iter_mut().chain(cams.iter_mut()) {
                for l in c.lines.iter_mut() {
                    if let Some(t) = l.0.filter(|&t| in_window(t)) {
                        let rest = l.1.split_once(',').map_or("", |x| x.1).to_string();
                        *l = (Some(t - jump), format!("{},{rest}", t - jump));
                        changed += 1;
                    }
                }
            }
            what = format!(
                "{changed} rows of {:.3} s stamped {:.3} s earlier (clock jump)",
                spec.duration_s, spec.jump_s
            );
        }
        FaultName::Outliers => {
            if lay.images() {
                return Err(CliError::Msg(
                    "outliers: only for measurement streams (features.csv)".into(),
                ));
            }
            let size = lay.calib.as_deref().and_then(kalibr_resolution);
            let mut rng = Rng(spec.seed ^ 0x005e_ed0f_fa17);
            for c in &mut cams {
                for l in c.lines.iter_mut() {
                    let Some(t) = l.0.filter(|&t| t >= at) else {
                        continue;
                    };
                    let f: Vec<&str> = l.1.split(',').collect();
                    let (Some(id), Some(u), Some(v)) = (
                        f.get(1),
                        f.get(2).and_then(|x| x.trim().parse::<f64>().ok()),
                        f.get(3).and_then(|x| x.trim().parse::<f64>().ok()),
                    ) else {
                        continue;
                    };
                    if rng.uniform() >= spec.fraction {
                        continue;
                    }
                    let r = 20.0 + 80.0 * rng.uniform();
                    let a = std::f64::consts::TAU * rng.uniform();
                    let (mut u2, mut v2) = (u + r * a.cos(), v + r * a.sin());
                    if let Some((w, h)) = size {
                        // reflected back into the image, still 20–100 px away
                        if !(0.0..w).contains(&u2) {
                            u2 = u - r * a.cos();
                        }
                        if !(0.0..h).contains(&v2) {
                            v2 = v - r * a.sin();
                        }
                        u2 = u2.clamp(0.0, w - 1.0);
                        v2 = v2.clamp(0.0, h - 1.0);
                    }
                    l.1 = format!("{t},{id},{u2:.3},{v2:.3}");
                    changed += 1;
                }
            }
            t_end = at;
            what = format!(
                "{changed} observations moved by 20-100 px ({:.1} % after the fault time)",
                spec.fraction * 100.0
            );
        }
    }
    if let (Some(c), Some(p)) = (&imu, &lay.imu) {
        c.write(p)?;
    }
    for (c, (p, _)) in cams.iter().zip(&lay.cams) {
        c.write(p)?;
    }
    Ok(Injected {
        t_start_ns: at,
        t_end_ns: t_end.max(at),
        changed,
        summary: format!(
            "{}: {} at t = {at} ns ({:.3} s, seed {}): {what}",
            output.display(),
            spec.kind.key(),
            spec.at_s,
            spec.seed
        ),
    })
}
