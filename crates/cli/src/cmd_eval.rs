//! `rootvio eval`: trajectory error against ground truth (ATE, RPE, NEES), as evo and ov_eval.

use crate::CliError;
use clap::Args;
use eval::{AlignMode, EvalOptions};
use std::path::{Path, PathBuf};
use trajectory::{Format, Trajectory};

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth trajectory (TUM, EuRoC csv, KITTI, OpenVINS; detected from the content).
    #[arg(long)]
    pub gt: PathBuf,
    /// Estimated trajectory (same formats; an OpenVINS 20-column file carries covariances).
    #[arg(long)]
    pub est: PathBuf,
    /// Format of --gt instead of detection: tum, euroc, kitti, openvins.
    #[arg(long)]
    pub gt_format: Option<Format>,
    /// Format of --est instead of detection: tum, euroc, kitti, openvins.
    #[arg(long)]
    pub est_format: Option<Format>,
    /// KITTI times file for --gt (one time in seconds per pose; default: `times.txt` beside
    /// the poses or `../sequences/NN/times.txt` for `poses/NN.txt`).
    #[arg(long)]
    pub gt_times: Option<PathBuf>,
    /// KITTI times file for --est (default found as for --gt-times).
    #[arg(long)]
    pub est_times: Option<PathBuf>,
    /// Stamp KITTI poses that have no times file at this fixed rate, Hz (pose k at k/HZ s)
    /// instead of refusing them.
    #[arg(long, value_name = "HZ")]
    pub kitti_rate: Option<f64>,
    /// OpenVINS covariance file for --est (`t` + upper triangle of the 6x6 [theta, p]
    /// covariance) to compute the NEES.
    #[arg(long)]
    pub est_cov: Option<PathBuf>,
    /// Alignment before the absolute errors: se3, sim3, posyaw (yaw + translation, for VIO) or
    /// none.
    #[arg(long, default_value = "posyaw")]
    pub align: AlignMode,
    /// Align on the first N associated poses only (1: ov_eval's single-pose alignment).
    #[arg(long, value_name = "N")]
    pub align_first: Option<usize>,
    /// Largest time difference for associating poses, seconds (as evo).
    #[arg(long, default_value = "0.01", value_parser = seconds_ns, value_name = "S")]
    pub t_max_diff: i64,
    /// Offset added to the estimate's time stamps, seconds.
    #[arg(long, default_value = "0", value_parser = seconds_ns, value_name = "S", allow_hyphen_values = true)]
    pub t_offset: i64,
    /// RPE frame deltas, comma separated (as `evo_rpe -d N -u f`).
    #[arg(long, value_delimiter = ',', default_value = "1", value_name = "N,..")]
    pub rpe_deltas: Vec<usize>,
    /// RPE segment lengths in metres, comma separated (default: 100-800 m for paths over 1 km,
    /// else 8-40 m).
    #[arg(long, value_delimiter = ',', value_name = "M,..")]
    pub rpe_lengths: Option<Vec<f64>>,
    /// Write the report (keys ate, rpe, nees) as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write PNG and SVG plots into this folder.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
}

fn seconds_ns(s: &str) -> Result<i64, String> {
    trajectory::parse_seconds_ns(s).ok_or_else(|| format!("'{s}' is not a time in seconds"))
}

/// Reads one trajectory; `flag` names the times option of this file in the messages.
fn read(
    path: &Path,
    format: Option<Format>,
    times: Option<&Path>,
    kitti_rate: Option<f64>,
    flag: &str,
) -> Result<Trajectory, CliError> {
    let format = match format {
        Some(f) => f,
        None => trajectory::sniff_format(path).map_err(CliError::msg)?,
    };
    match format {
        Format::Tum => trajectory::read_tum(path),
        Format::Euroc => trajectory::read_euroc(path),
        Format::Kitti => match (times, kitti_rate) {
            (None, Some(hz)) if trajectory::find_kitti_times(path).is_none() => {
                trajectory::read_kitti_at_rate(path, hz)
            }
            _ => trajectory::read_kitti(path, times),
        },
        Format::OpenVins => trajectory::read_openvins(path),
    }
    .map_err(|e| match e {
        trajectory::TrajectoryError::NoKittiTimes { path, looked } => CliError::Msg(format!(
            "{}: KITTI poses carry no time stamps and no times file was found (looked for \
             {looked}); pass it with {flag} FILE, or --kitti-rate HZ to stamp the poses at a \
             fixed rate",
            path.display()
        )),
        e => CliError::msg(e),
    })
}

pub fn execute(a: EvalArgs) -> Result<(), CliError> {
    if let Some(hz) = a.kitti_rate
        && !(hz > 0.0 && hz.is_finite())
    {
        return Err(CliError::Msg(format!(
            "--kitti-rate: {hz} is not a positive rate in Hz"
        )));
    }
    let gt = read(
        &a.gt,
        a.gt_format,
        a.gt_times.as_deref(),
        a.kitti_rate,
        "--gt-times",
    )?;
    let mut est = read(
        &a.est,
        a.est_format,
        a.est_times.as_deref(),
        a.kitti_rate,
        "--est-times",
    )?;
    if let Some(c) = &a.est_cov {
        let covs = trajectory::read_openvins_cov6(c).map_err(CliError::msg)?;
        if covs.len() != est.len() || covs.iter().zip(&est.poses).any(|(c, p)| c.t_ns != p.t_ns) {
            return Err(CliError::Msg(format!(
                "{}: its {} time stamps are not those of the {} poses of {}",
                c.display(),
                covs.len(),
                est.len(),
                a.est.display()
            )));
        }
        est.cov = Some(covs.iter().map(|c| c.marginals()).collect());
    }
    if a.rpe_deltas.contains(&0) {
        return Err(CliError::Msg(
            "--rpe-deltas: a delta must be at least 1 frame".into(),
        ));
    }
    if let Some(l) = &a.rpe_lengths
        && l.iter().any(|&l| !(l > 0.0 && l.is_finite()))
    {
        return Err(CliError::Msg(
            "--rpe-lengths: lengths must be positive metres".into(),
        ));
    }
    if a.t_max_diff < 0 {
        return Err(CliError::Msg("--t-max-diff must not be negative".into()));
    }
    let opt = EvalOptions {
        align: a.align,
        align_first: a.align_first,
        t_max_diff_ns: a.t_max_diff,
        t_offset_ns: a.t_offset,
        rpe_deltas: a.rpe_deltas.clone(),
        rpe_lengths: a.rpe_lengths.clone(),
    };
    let ev = eval::evaluate(&gt, &est, &opt).map_err(CliError::msg)?;
    for w in &ev.warnings {
        eprintln!("rootvio: warning: {w}");
    }
    outln!(
        "ground truth {} ({} poses), estimate {} ({} poses)",
        a.gt.display(),
        gt.len(),
        a.est.display(),
        est.len()
    );
    out!("{}", ev.report.table());
    if let Some(j) = &a.json {
        std::fs::write(j, ev.report.to_json() + "\n")
            .map_err(|e| CliError::Msg(format!("{}: {e}", j.display())))?;
        outln!("report written to {}", j.display());
    }
    if let Some(d) = &a.plot {
        let files = eval::plot::write_plots(&ev, d).map_err(CliError::msg)?;
        outln!("{} plots written to {}", files.len(), d.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct P {
        #[command(flatten)]
        a: EvalArgs,
    }

    fn run(args: &[&str]) -> Result<(), CliError> {
        let p = P::try_parse_from(std::iter::once("eval").chain(args.iter().copied()))
            .map_err(CliError::msg)?;
        execute(p.a)
    }

    #[test]
    fn eval_writes_json_and_reports_bad_lines() {
        let dir = tempfile::tempdir().unwrap();
        let gt = dir.path().join("gt.tum");
        let est = dir.path().join("est.tum");
        let mut text = String::new();
        for k in 0..20 {
            let (x, y) = ((k as f64 * 0.3).cos(), (k as f64 * 0.3).sin());
            text += &format!("{}.5 {x} {y} {} 0 0 0 1\n", k, 0.1 * k as f64);
        }
        std::fs::write(&gt, &text).unwrap();
        std::fs::write(&est, &text).unwrap();
        let json = dir.path().join("r.json");
        let (g, e, j) = (
            gt.to_str().unwrap(),
            est.to_str().unwrap(),
            json.to_str().unwrap(),
        );
        run(&[
            "--gt",
            g,
            "--est",
            e,
            "--align",
            "se3",
            "--json",
            j,
            "--t-offset",
            "-0.001",
        ])
        .unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(v["ate"]["align"], "se3");
        assert!(v["ate"]["rmse_m"].as_f64().unwrap() < 1e-12);
        assert_eq!(v["ate"]["n"], 20);

        std::fs::write(&est, text.replacen(" 0 0 0 1\n", " 0 0 0 0\n", 3)).unwrap();
        let err = run(&["--gt", g, "--est", e]).unwrap_err().to_string();
        assert!(err.contains("est.tum:1: quaternion of zero norm"), "{err}");
        let err = run(&["--gt", g, "--est", g, "--align", "fancy"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown alignment"), "{err}");
    }
}
