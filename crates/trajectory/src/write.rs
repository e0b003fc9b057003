//! Trajectory writers: one pose per line, f64 in shortest round-trip form, times exact.

use crate::text::format_seconds;
use crate::{
    Format, NavStateRecord, PoseCov, Result, StampedCov6, StampedPose, Trajectory, TrajectoryError,
};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

const TUM_HEADER: &str = "# t[s] tx ty tz qx qy qz qw";
const EUROC_HEADER: &str = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []";
const EUROC_STATE_HEADER: &str = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]";
const OPENVINS_HEADER: &str = "# timestamp(s) tx ty tz qx qy qz qw Pr11 Pr12 Pr13 Pr22 Pr23 Pr33 Pt11 Pt12 Pt13 Pt22 Pt23 Pt33";

/// Incremental trajectory writer (for estimators writing as they run): validates strictly
/// increasing time and flushes on [`PoseWriter::finish`].
pub struct PoseWriter {
    path: PathBuf,
    out: BufWriter<File>,
    format: Format,
    last: Option<i64>,
    line: String,
}

impl PoseWriter {
    /// Creates (truncates) `path` and writes the format's header (none for KITTI).
    pub fn create(path: &Path, format: Format) -> Result<Self> {
        let file = File::create(path).map_err(|e| TrajectoryError::io(path, e))?;
        let mut w = Self {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            format,
            last: None,
            line: String::with_capacity(256),
        };
        let header = match format {
            Format::Tum => Some(TUM_HEADER),
            Format::Euroc => Some(EUROC_HEADER),
            Format::OpenVins => Some(OPENVINS_HEADER),
            Format::Kitti => None,
        };
        if let Some(h) = header {
            w.raw(h)?;
        }
        Ok(w)
    }

    fn raw(&mut self, s: &str) -> Result<()> {
        writeln!(self.out, "{s}").map_err(|e| TrajectoryError::io(&self.path, e))
    }

    /// Writes one pose (OpenVINS format: 8 columns).
    pub fn write(&mut self, p: &StampedPose) -> Result<()> {
        self.write_opt(p, None)
    }

    /// Writes one pose with its covariance (OpenVINS format: 20 columns; other formats ignore
    /// the covariance).
    pub fn write_with_cov(&mut self, p: &StampedPose, cov: &PoseCov) -> Result<()> {
        self.write_opt(p, Some(cov))
    }

    fn write_opt(&mut self, p: &StampedPose, cov: Option<&PoseCov>) -> Result<()> {
        use std::fmt::Write as _;
        if let Some(l) = self.last
            && p.t_ns <= l
        {
            return Err(TrajectoryError::file(
                &self.path,
                format!(
                    "pose at {} ns written after {} ns: times must increase",
                    p.t_ns, l
                ),
            ));
        }
        self.last = Some(p.t_ns);
        let t = &p.pose.t;
        let [qw, qx, qy, qz] = p.pose.r.wxyz();
        let s = &mut self.line;
        s.clear();
        // Writing into a String cannot fail.
        let _ = match self.format {
            Format::Tum | Format::OpenVins => write!(
                s,
                "{} {} {} {} {} {} {} {}",
                format_seconds(p.t_ns),
                t.x,
                t.y,
                t.z,
                qx,
                qy,
                qz,
                qw
            ),
            Format::Euroc => write!(
                s,
                "{},{},{},{},{},{},{},{}",
                p.t_ns, t.x, t.y, t.z, qw, qx, qy, qz
            ),
            Format::Kitti => {
                let m = p.pose.r.matrix();
                write!(
                    s,
                    "{} {} {} {} {} {} {} {} {} {} {} {}",
                    m[(0, 0)],
                    m[(0, 1)],
                    m[(0, 2)],
                    t.x,
                    m[(1, 0)],
                    m[(1, 1)],
                    m[(1, 2)],
                    t.y,
                    m[(2, 0)],
                    m[(2, 1)],
                    m[(2, 2)],
                    t.z
                )
            }
        };
        if let (Format::OpenVins, Some((o, pc))) = (self.format, cov) {
            for m in [o, pc] {
                for (r, c) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)] {
                    let _ = write!(s, " {}", m[r][c]);
                }
            }
        }
        let line = std::mem::take(&mut self.line);
        let res = self.raw(&line);
        self.line = line;
        res
    }

    /// Flushes the file.
    pub fn finish(mut self) -> Result<()> {
        self.out
            .flush()
            .map_err(|e| TrajectoryError::io(&self.path, e))
    }
}

fn write_all(path: &Path, format: Format, traj: &Trajectory) -> Result<()> {
    let mut w = PoseWriter::create(path, format)?;
    match &traj.cov {
        Some(c) if format == Format::OpenVins => {
            if c.len() != traj.poses.len() {
                return Err(TrajectoryError::file(
                    path,
                    format!("{} covariances for {} poses", c.len(), traj.poses.len()),
                ));
            }
            for (p, c) in traj.poses.iter().zip(c) {
                w.write_with_cov(p, c)?;
            }
        }
        _ => {
            for p in &traj.poses {
                w.write(p)?;
            }
        }
    }
    w.finish()
}

/// Writes a TUM file (`t tx ty tz qx qy qz qw`).
pub fn write_tum(path: &Path, traj: &Trajectory) -> Result<()> {
    write_all(path, Format::Tum, traj)
}

/// Writes an 8-column EuRoC pose csv (`t_ns, p, q_wxyz`).
pub fn write_euroc(path: &Path, traj: &Trajectory) -> Result<()> {
    write_all(path, Format::Euroc, traj)
}

/// Writes an OpenVINS trajectory: 20 columns when `traj.cov` is present, else 8.
pub fn write_openvins(path: &Path, traj: &Trajectory) -> Result<()> {
    write_all(path, Format::OpenVins, traj)
}

/// Incremental writer of an OpenVINS 6×6 covariance file (see [`write_openvins_cov6`]).
pub struct Cov6Writer {
    path: PathBuf,
    out: BufWriter<File>,
    line: String,
}

impl Cov6Writer {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let f = File::create(path).map_err(|e| TrajectoryError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            out: BufWriter::new(f),
            line: String::with_capacity(512),
        })
    }

    /// Writes one covariance.
    pub fn write(&mut self, c: &StampedCov6) -> Result<()> {
        use std::fmt::Write as _;
        self.line.clear();
        self.line.push_str(&format_seconds(c.t_ns));
        for r in 0..6 {
            for k in r..6 {
                // Writing into a String cannot fail.
                let _ = write!(self.line, " {:e}", c.cov[r][k]);
            }
        }
        writeln!(self.out, "{}", self.line).map_err(|e| TrajectoryError::io(&self.path, e))
    }

    /// Flushes the file.
    pub fn finish(mut self) -> Result<()> {
        self.out
            .flush()
            .map_err(|e| TrajectoryError::io(&self.path, e))
    }
}

/// Writes an OpenVINS 6×6 covariance file (`t` in seconds and the 21 values of the upper
/// triangle, row by row, of the `[θ, p]` covariance), as [`crate::read_openvins_cov6`] reads.
pub fn write_openvins_cov6(path: &Path, covs: &[StampedCov6]) -> Result<()> {
    let mut w = Cov6Writer::create(path)?;
    for c in covs {
        w.write(c)?;
    }
    w.finish()
}

/// Writes KITTI poses (3×4 row-major) and, with `times`, a times file (seconds, 9 decimals).
pub fn write_kitti(path: &Path, traj: &Trajectory, times: Option<&Path>) -> Result<()> {
    write_all(path, Format::Kitti, traj)?;
    if let Some(tp) = times {
        let f = File::create(tp).map_err(|e| TrajectoryError::io(tp, e))?;
        let mut out = BufWriter::new(f);
        for p in &traj.poses {
            writeln!(out, "{}", format_seconds(p.t_ns)).map_err(|e| TrajectoryError::io(tp, e))?;
        }
        out.flush().map_err(|e| TrajectoryError::io(tp, e))?;
    }
    Ok(())
}

/// Writes a 17-column EuRoC ground-truth csv (t_ns, p, q_wxyz, v, b_g, b_a).
pub fn write_euroc_states(path: &Path, states: &[NavStateRecord]) -> Result<()> {
    let f = File::create(path).map_err(|e| TrajectoryError::io(path, e))?;
    let mut out = BufWriter::new(f);
    let io = |e| TrajectoryError::io(path, e);
    writeln!(out, "{EUROC_STATE_HEADER}").map_err(io)?;
    let mut last: Option<i64> = None;
    for s in states {
        if let Some(l) = last
            && s.t_ns <= l
        {
            return Err(TrajectoryError::file(
                path,
                format!(
                    "state at {} ns written after {} ns: times must increase",
                    s.t_ns, l
                ),
            ));
        }
        last = Some(s.t_ns);
        let t = &s.pose.t;
        let [qw, qx, qy, qz] = s.pose.r.wxyz();
        let (v, g, a) = (&s.vel, &s.bias_gyro, &s.bias_accel);
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.t_ns, t.x, t.y, t.z, qw, qx, qy, qz, v.x, v.y, v.z, g.x, g.y, g.z, a.x, a.y, a.z
        )
        .map_err(io)?;
    }
    out.flush().map_err(io)
}
