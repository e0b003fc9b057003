//! Trajectory readers (streaming, one line at a time).

use crate::text::{Lines, fields, num, parse_ns, parse_seconds_ns};

fn perr(path: &Path, line: usize, msg: impl Into<String>) -> TrajectoryError {
    TrajectoryError::parse(path, line, msg)
}
use crate::{
    Format, NavStateRecord, PoseCov, Result, StampedCov6, StampedPose, Trajectory, TrajectoryError,
};
use geometry::{SE3, SO3};
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

/// A quaternion from file values (w, x, y, z): zero norm is an error; values already of unit
/// norm to machine precision are kept bit for bit (so written files read back identically),
/// others are normalized.
fn quat(path: &Path, line: usize, w: f64, x: f64, y: f64, z: f64) -> Result<SO3<f64>> {
    let q = Quaternion::new(w, x, y, z);
    let n2 = q.norm_squared();
    if n2 <= 1e-24 {
        return Err(perr(path, line, "quaternion of zero norm"));
    }
    if (n2 - 1.0).abs() <= 4.0 * f64::EPSILON {
        Ok(SO3::from_unit_quaternion(UnitQuaternion::new_unchecked(q)))
    } else {
        Ok(SO3::from_unit_quaternion(UnitQuaternion::new_normalize(q)))
    }
}

/// Enforces strictly increasing time stamps.
fn check_order(path: &Path, line: usize, prev: Option<i64>, t: i64) -> Result<()> {
    match prev {
        Some(p) if t == p => Err(perr(path, line, format!("duplicate time stamp {t} ns"))),
        Some(p) if t < p => Err(perr(
            path,
            line,
            format!("time stamp {t} ns is before the previous one ({p} ns): not sorted"),
        )),
        _ => Ok(()),
    }
}

fn nums<const N: usize>(path: &Path, line: usize, f: &[&str], off: usize) -> Result<[f64; N]> {
    let mut out = [0.0; N];
    for (k, o) in out.iter_mut().enumerate() {
        *o = num(path, line, f[off + k], &format!("{}", off + k + 1))?;
    }
    Ok(out)
}

fn expect_cols(path: &Path, line: usize, f: &[&str], ok: &[usize], what: &str) -> Result<()> {
    if ok.contains(&f.len()) {
        Ok(())
    } else {
        Err(perr(
            path,
            line,
            format!("expected {what}, found {} fields", f.len()),
        ))
    }
}

fn seconds(path: &Path, line: usize, s: &str) -> Result<i64> {
    parse_seconds_ns(s)
        .ok_or_else(|| perr(path, line, format!("cannot parse time '{s}' (seconds)")))
}

fn empty(path: &Path) -> TrajectoryError {
    TrajectoryError::file(path, "no poses in file")
}

/// Upper triangle (row-major, 6 values) → symmetric 3×3.
fn sym3(u: &[f64]) -> [[f64; 3]; 3] {
    [[u[0], u[1], u[2]], [u[1], u[3], u[4]], [u[2], u[4], u[5]]]
}

/// Streams whitespace-separated pose lines `t tx ty tz qx qy qz qw [cov12]`, calling
/// `row(pose, cov)` for each (validated as the whole-file readers do); returns the row count.
fn for_each_tum_like(
    path: &Path,
    allow_cov: bool,
    mut row: impl FnMut(StampedPose, Option<PoseCov>) -> Result<()>,
) -> Result<usize> {
    let mut lines = Lines::open(path)?;
    let mut n = 0;
    let mut with_cov = None;
    let mut prev = None;
    while let Some((ln, s)) = lines.next_line()? {
        let f = fields(s, false);
        let ok: &[usize] = if allow_cov { &[8, 20] } else { &[8] };
        let what = if allow_cov {
            "8 or 20 fields (t tx ty tz qx qy qz qw [Pr11..Pr33 Pt11..Pt33])"
        } else {
            "8 fields (t tx ty tz qx qy qz qw)"
        };
        expect_cols(path, ln, &f, ok, what)?;
        if *with_cov.get_or_insert(f.len() == 20) != (f.len() == 20) {
            return Err(perr(path, ln, "mixes lines with and without covariance"));
        }
        let t = seconds(path, ln, f[0])?;
        check_order(path, ln, prev, t)?;
        prev = Some(t);
        let v: [f64; 7] = nums(path, ln, &f, 1)?;
        let r = quat(path, ln, v[6], v[3], v[4], v[5])?;
        let cov = if f.len() == 20 {
            let c: [f64; 12] = nums(path, ln, &f, 8)?;
            Some((sym3(&c[..6]), sym3(&c[6..])))
        } else {
            None
        };
        row(
            StampedPose {
                t_ns: t,
                pose: SE3::new(r, Vector3::new(v[0], v[1], v[2])),
            },
            cov,
        )?;
        n += 1;
    }
    if n == 0 {
        return Err(empty(path));
    }
    Ok(n)
}

fn read_tum_like(path: &Path, allow_cov: bool) -> Result<Trajectory> {
    let mut poses = Vec::new();
    let mut covs: Vec<PoseCov> = Vec::new();
    for_each_tum_like(path, allow_cov, |p, c| {
        poses.push(p);
        covs.extend(c);
        Ok(())
    })?;
    let cov = (!covs.is_empty()).then_some(covs);
    Ok(Trajectory { poses, cov })
}

/// Streams an OpenVINS (or TUM) trajectory file as [`read_openvins`] reads it, one
/// `row(pose, covariance)` call per line, without holding the file: for evaluations of long
/// runs. Returns the number of rows.
pub fn for_each_openvins(
    path: &Path,
    row: impl FnMut(StampedPose, Option<PoseCov>) -> Result<()>,
) -> Result<usize> {
    for_each_tum_like(path, true, row)
}

/// Reads a TUM file: `t tx ty tz qx qy qz qw` per line, t in seconds.
pub fn read_tum(path: &Path) -> Result<Trajectory> {
    read_tum_like(path, false)
}

/// Reads an OpenVINS trajectory file: 8 columns (as TUM) or 20 columns (TUM + upper triangles
/// `Pr11 Pr12 Pr13 Pr22 Pr23 Pr33 Pt11 Pt12 Pt13 Pt22 Pt23 Pt33` of the orientation and
/// position covariances).
pub fn read_openvins(path: &Path) -> Result<Trajectory> {
    read_tum_like(path, true)
}

/// Streams the rows of an EuRoC csv (`t_ns, p, q_wxyz, ...`), at least `min_cols` columns,
/// calling `row(line, t, pose, fields)` for each.
fn read_euroc_rows(
    path: &Path,
    min_cols: usize,
    mut row: impl FnMut(&Path, usize, i64, SE3<f64>, &[&str]) -> Result<()>,
) -> Result<()> {
    let mut lines = Lines::open(path)?;
    let mut prev = None;
    let mut any = false;
    let mut first = true;
    while let Some((ln, s)) = lines.next_line()? {
        let f = fields(s, true);
        // A header line without '#' (some exports) is allowed as the first line.
        if first && f[0].starts_with(|c: char| c.is_ascii_alphabetic()) {
            first = false;
            continue;
        }
        first = false;
        if f.len() < min_cols {
            return Err(perr(
                path,
                ln,
                format!(
                    "expected at least {min_cols} comma-separated fields, found {}",
                    f.len()
                ),
            ));
        }
        let t = parse_ns(f[0])
            .ok_or_else(|| perr(path, ln, format!("cannot parse time '{}' (ns)", f[0])))?;
        check_order(path, ln, prev, t)?;
        prev = Some(t);
        let v: [f64; 7] = nums(path, ln, &f, 1)?;
        let r = quat(path, ln, v[3], v[4], v[5], v[6])?;
        let pose = SE3::new(r, Vector3::new(v[0], v[1], v[2]));
        row(path, ln, t, pose, &f)?;
        any = true;
    }
    if !any {
        return Err(empty(path));
    }
    Ok(())
}

/// Reads the poses of an EuRoC ground-truth csv (8 or more columns; time in ns, quaternion
/// w first).
pub fn read_euroc(path: &Path) -> Result<Trajectory> {
    let mut poses = Vec::new();
    read_euroc_rows(path, 8, |_, _, t, pose, _| {
        poses.push(StampedPose { t_ns: t, pose });
        Ok(())
    })?;
    Ok(Trajectory::from_poses(poses))
}

/// Reads the full navigation states of an EuRoC ground-truth csv (17 columns: t, p, q_wxyz,
/// v, b_g, b_a).
pub fn read_euroc_states(path: &Path) -> Result<Vec<NavStateRecord>> {
    let mut out = Vec::new();
    read_euroc_rows(path, 17, |p, ln, t, pose, f| {
        let v: [f64; 9] = nums(p, ln, f, 8)?;
        out.push(NavStateRecord {
            t_ns: t,
            pose,
            vel: Vector3::new(v[0], v[1], v[2]),
            bias_gyro: Vector3::new(v[3], v[4], v[5]),
            bias_accel: Vector3::new(v[6], v[7], v[8]),
        });
        Ok(())
    })?;
    Ok(out)
}

/// Where a KITTI times file for `poses` may be: `times.txt` beside it, and for the odometry
/// layout `poses/NN.txt` → `../sequences/NN/times.txt`.
pub fn kitti_times_candidates(poses: &Path) -> Vec<std::path::PathBuf> {
    let dir = poses.parent().unwrap_or(Path::new(""));
    let mut out = vec![dir.join("times.txt")];
    if let Some(stem) = poses.file_stem() {
        out.push(
            dir.join("..")
                .join("sequences")
                .join(stem)
                .join("times.txt"),
        );
    }
    out
}

/// The first existing file of [`kitti_times_candidates`].
pub fn find_kitti_times(poses: &Path) -> Option<std::path::PathBuf> {
    kitti_times_candidates(poses)
        .into_iter()
        .find(|p| p.is_file())
}

/// Reads KITTI poses (12 numbers per line, `[R | t]` row-major), stamped with the times file
/// `times` (one time in seconds per line, same count). Without `times`, the file found by
/// [`find_kitti_times`] is used; if there is none, it is an error (KITTI poses carry no
/// time stamps; see [`read_kitti_at_rate`] for a fixed rate).
pub fn read_kitti(path: &Path, times: Option<&Path>) -> Result<Trajectory> {
    let mut poses = read_kitti_poses(path)?;
    let found;
    let tp = match times {
        Some(t) => t,
        None => {
            found = find_kitti_times(path).ok_or_else(|| TrajectoryError::NoKittiTimes {
                path: path.to_path_buf(),
                looked: kitti_times_candidates(path)
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
            found.as_path()
        }
    };
    stamp_kitti(path, &mut poses, tp)?;
    Ok(Trajectory::from_poses(poses))
}

/// Reads KITTI poses stamped at a fixed rate: pose k at k / `rate_hz` seconds. Only for files
/// whose times are known to be uniform; prefer [`read_kitti`] with the times file.
pub fn read_kitti_at_rate(path: &Path, rate_hz: f64) -> Result<Trajectory> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(TrajectoryError::file(
            path,
            format!("KITTI fixed rate must be a positive number of Hz, got {rate_hz}"),
        ));
    }
    let mut poses = read_kitti_poses(path)?;
    let period_ns = 1e9 / rate_hz;
    for (k, p) in poses.iter_mut().enumerate() {
        p.t_ns = (k as f64 * period_ns).round() as i64;
    }
    Ok(Trajectory::from_poses(poses))
}

/// The poses of a KITTI file, stamped k seconds (placeholder stamps, replaced by the callers).
fn read_kitti_poses(path: &Path) -> Result<Vec<StampedPose>> {
    let mut lines = Lines::open(path)?;
    let mut poses = Vec::new();
    while let Some((ln, s)) = lines.next_line()? {
        let f = fields(s, false);
        expect_cols(path, ln, &f, &[12], "12 numbers (3x4 [R | t] row-major)")?;
        let v: [f64; 12] = nums(path, ln, &f, 0)?;
        let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        let orth = (m.transpose() * m - Matrix3::identity()).amax();
        if orth > 1e-4 || m.determinant() <= 0.0 {
            return Err(perr(
                path,
                ln,
                format!(
                    "not a rotation matrix (|RᵀR − I| = {orth:.2e}, det {:.3})",
                    m.determinant()
                ),
            ));
        }
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        poses.push(StampedPose {
            t_ns: poses.len() as i64 * 1_000_000_000,
            pose: SE3::new(
                SO3::from_unit_quaternion(q),
                Vector3::new(v[3], v[7], v[11]),
            ),
        });
    }
    if poses.is_empty() {
        return Err(empty(path));
    }
    Ok(poses)
}

/// Stamps `poses` (read from `path`) with the times file `tp`.
fn stamp_kitti(path: &Path, poses: &mut [StampedPose], tp: &Path) -> Result<()> {
    let mut tl = Lines::open(tp)?;
    let mut k = 0;
    let mut prev = None;
    while let Some((ln, s)) = tl.next_line()? {
        let f = fields(s, false);
        expect_cols(tp, ln, &f, &[1], "one time stamp (seconds)")?;
        let t = seconds(tp, ln, f[0])?;
        check_order(tp, ln, prev, t)?;
        prev = Some(t);
        if k >= poses.len() {
            return Err(perr(
                tp,
                ln,
                format!(
                    "more time stamps than the {} poses of {}",
                    poses.len(),
                    path.display()
                ),
            ));
        }
        poses[k].t_ns = t;
        k += 1;
    }
    if k != poses.len() {
        return Err(TrajectoryError::file(
            tp,
            format!(
                "{k} time stamps for {} poses in {}",
                poses.len(),
                path.display()
            ),
        ));
    }
    Ok(())
}

/// Reads OpenVINS's covariance file: per line `t` and the upper triangle (row-major, 21 values)
/// of the 6×6 covariance of `[θ, p]`.
pub fn read_openvins_cov6(path: &Path) -> Result<Vec<StampedCov6>> {
    let mut lines = Lines::open(path)?;
    let mut out = Vec::new();
    let mut prev = None;
    while let Some((ln, s)) = lines.next_line()? {
        let f = fields(s, false);
        expect_cols(
            path,
            ln,
            &f,
            &[22],
            "22 fields (t and 21 upper-triangle values)",
        )?;
        let t = seconds(path, ln, f[0])?;
        check_order(path, ln, prev, t)?;
        prev = Some(t);
        let u: [f64; 21] = nums(path, ln, &f, 1)?;
        let mut cov = [[0.0; 6]; 6];
        let upper = (0..6).flat_map(|r| (r..6).map(move |c| (r, c)));
        for ((r, c), v) in upper.zip(u) {
            cov[r][c] = v;
            cov[c][r] = v;
        }
        out.push(StampedCov6 { t_ns: t, cov });
    }
    if out.is_empty() {
        return Err(empty(path));
    }
    Ok(out)
}

/// Reads a TUM estimate and attaches the marginal orientation/position covariances of an
/// OpenVINS 6×6 covariance file; both must have the same time stamps, line for line.
pub fn read_tum_with_cov6(traj: &Path, cov: &Path) -> Result<Trajectory> {
    let mut t = read_tum(traj)?;
    let c = read_openvins_cov6(cov)?;
    if c.len() != t.poses.len() {
        return Err(TrajectoryError::file(
            cov,
            format!(
                "{} covariances for {} poses in {}",
                c.len(),
                t.poses.len(),
                traj.display()
            ),
        ));
    }
    if let Some((k, (p, q))) = t
        .poses
        .iter()
        .zip(&c)
        .enumerate()
        .find(|(_, (p, q))| p.t_ns != q.t_ns)
    {
        return Err(TrajectoryError::file(
            cov,
            format!(
                "covariance {} is at {} ns but pose {} of {} at {} ns",
                k + 1,
                q.t_ns,
                k + 1,
                traj.display(),
                p.t_ns
            ),
        ));
    }
    t.cov = Some(c.iter().map(StampedCov6::marginals).collect());
    Ok(t)
}

/// Guesses the format from the first data line: commas → EuRoC; 8 fields → TUM; 12 → KITTI;
/// 20 → OpenVINS.
pub fn sniff_format(path: &Path) -> Result<Format> {
    let mut lines = Lines::open(path)?;
    let mut header_skipped = false;
    loop {
        let Some((ln, s)) = lines.next_line()? else {
            return Err(empty(path));
        };
        if s.contains(',') {
            let f = fields(s, true);
            if !header_skipped && f[0].starts_with(|c: char| c.is_ascii_alphabetic()) {
                header_skipped = true;
                continue;
            }
            return Ok(Format::Euroc);
        }
        return match fields(s, false).len() {
            8 => Ok(Format::Tum),
            12 => Ok(Format::Kitti),
            20 => Ok(Format::OpenVins),
            22 => Err(perr(
                path,
                ln,
                "this is an OpenVINS 6x6 covariance file (t + 21 values), not a trajectory",
            )),
            n => Err(perr(
                path,
                ln,
                format!(
                    "unknown trajectory format: {n} fields (TUM 8, KITTI 12, OpenVINS 20, EuRoC csv)"
                ),
            )),
        };
    }
}

/// Reads a trajectory of any supported format, detected by [`sniff_format`] (KITTI: with the
/// times file found by [`find_kitti_times`], an error without one).
pub fn read_auto(path: &Path) -> Result<Trajectory> {
    match sniff_format(path)? {
        Format::Tum => read_tum(path),
        Format::Euroc => read_euroc(path),
        Format::Kitti => read_kitti(path, None),
        Format::OpenVins => read_openvins(path),
    }
}
