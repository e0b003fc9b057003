//! `rootvio batch MANIFEST --out OUT`: sequences × back ends × precisions × option sets × seeds
//! → one table.
//!
//! The manifest (TOML, see `datasets/batch/example.toml`) lists the sequences (a dataset path,
//! or a `simulate` spec that the batch generates into `OUT/data/<name>` first), the back ends,
//! precisions and named option sets; their product is the list of runs, numbered in manifest
//! order (sequences outermost, then back ends, precisions, option sets). Each run is a child
//! process of this binary (`rootvio run … --report OUT/runs/<id>/report.json --quiet`) whose
//! output goes to `OUT/runs/<id>/log.txt`; the child writes its report atomically, so a
//! complete (not partial) `report.json` means the run is done and is never redone. A failed run
//! leaves `OUT/runs/<id>/error.txt` (its one-line error) and does not stop the batch.
//!
//! Modes: local (a pool of `--jobs N` children, then the tables); `--slurm DIR` (writes a Slurm
//! job array, one task per run, running `rootvio batch MANIFEST --out OUT --task K`); `--task K`
//! (run K alone); `--collect` (the tables from the per-run reports); `--list` (the runs and
//! their state). Tables: `OUT/results.csv` (one row per run), `OUT/summary.csv` (per
//! configuration: mean, median and worst over the sequences) and `OUT/results.md` (both).

use crate::CliError;
use crate::run_config::{BackendKind, line_of};
use clap::Args;
use geometry::Precision;
use serde::Deserialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use toml::Spanned;

#[derive(Args, Debug)]
pub struct BatchArgs {
    /// Batch manifest (TOML): sequences, backends, precisions, options, seeds.
    pub manifest: PathBuf,
    /// Output folder: data/ (simulated sequences), runs/<id>/ (report.json, log.txt),
    /// results.csv, summary.csv, results.md.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Runs at a time (local mode); with --slurm, the array's limit of simultaneous tasks.
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Write a Slurm job array into DIR (rootvio-batch.sbatch, one task per run) and exit.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["task", "collect", "list"])]
    pub slurm: Option<PathBuf>,
    /// Run only run K (0-based, manifest order; what a Slurm array task runs).
    #[arg(long, value_name = "K", conflicts_with_all = ["collect", "list"])]
    pub task: Option<usize>,
    /// Only gather the per-run reports into the tables (after a Slurm array).
    #[arg(long, conflicts_with = "list")]
    pub collect: bool,
    /// List the runs (index, id, state) and exit.
    #[arg(long)]
    pub list: bool,
    /// No per-run progress lines.
    #[arg(long)]
    pub quiet: bool,
}

// ---------------------------------------------------------------------------------------------
// Manifest

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    sequences: Vec<Spanned<SequenceSpec>>,
    #[serde(default)]
    backends: Option<Spanned<Vec<BackendKind>>>,
    #[serde(default)]
    precisions: Option<Spanned<Vec<Precision>>>,
    #[serde(default)]
    options: Vec<Spanned<OptionSpec>>,
    #[serde(default)]
    seeds: Option<Spanned<Vec<u64>>>,
    #[serde(default)]
    config: Option<PathBuf>,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    slurm: SlurmSpec,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct SequenceSpec {
    name: Option<String>,
    dataset: Option<PathBuf>,
    format: Option<String>,
    simulate: Option<SimulateSpec>,
    #[serde(default)]
    args: Vec<String>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct SimulateSpec {
    #[serde(deserialize_with = "by_name")]
    format: SimFormat,
    duration: Option<f64>,
    seed: Option<u64>,
    #[serde(default)]
    args: Vec<String>,
}

/// The simulator's own output formats, by the names its `FromStr` reads.
type SimFormat = sim::OutputFormat;

/// Deserializes a choice through the library type's `FromStr` (one spelling per choice).
fn by_name<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: std::str::FromStr<Err = String>,
{
    let s = String::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct OptionSpec {
    name: String,
    #[serde(default)]
    args: Vec<String>,
    /// Only with these back ends (default: all).
    backends: Option<Vec<BackendKind>>,
}

/// The `[slurm]` section: `#SBATCH` lines of the job array.
#[derive(Deserialize, Debug, Default, Clone)]
#[serde(deny_unknown_fields)]
struct SlurmSpec {
    job_name: Option<String>,
    partition: Option<String>,
    time: Option<String>,
    cpus_per_task: Option<u32>,
    mem: Option<String>,
    /// More `#SBATCH` options, verbatim (e.g. `"--account=vio"`).
    #[serde(default)]
    extra: Vec<String>,
}

/// Where a sequence's data comes from.
#[derive(Clone, Debug)]
enum Source {
    Dataset {
        path: PathBuf,
        format: Option<String>,
    },
    Simulate {
        format: SimFormat,
        duration: Option<f64>,
        seed: u64,
        args: Vec<String>,
    },
}

/// One sequence of the batch (a simulated one per seed).
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Unique name (`OUT/data/<name>` for simulated ones).
    pub name: String,
    /// Simulation seed.
    pub seed: Option<u64>,
    source: Source,
    args: Vec<String>,
}

/// One run: a sequence with a back end, a precision and an option set.
#[derive(Clone, Debug)]
pub struct Run {
    /// Folder name under `OUT/runs/`.
    pub id: String,
    /// Index into [`Plan::sequences`].
    pub seq: usize,
    /// Back end.
    pub backend: BackendKind,
    /// Precision.
    pub precision: Precision,
    /// Option-set name.
    pub option: String,
    option_args: Vec<String>,
}

/// The expanded manifest.
#[derive(Debug)]
pub struct Plan {
    /// The manifest, absolute.
    pub manifest: PathBuf,
    /// The output folder, absolute.
    pub out: PathBuf,
    /// Sequences in manifest order.
    pub sequences: Vec<Sequence>,
    /// Runs in manifest order (the `--task` index).
    pub runs: Vec<Run>,
    config: Option<PathBuf>,
    args: Vec<String>,
    slurm: SlurmSpec,
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !s.starts_with('.')
}

fn backend_name(b: BackendKind) -> &'static str {
    match b {
        BackendKind::Smoother => "smoother",
        BackendKind::Filter => "filter",
    }
}

impl Plan {
    /// Parses a manifest; `name` stands for the file in errors (`FILE:LINE: message`), `base`
    /// resolves its relative paths, `out` is the output folder.
    pub fn parse(text: &str, name: &str, base: &Path, out: &Path) -> Result<Self, CliError> {
        let at = |span: std::ops::Range<usize>, msg: String| {
            CliError::Msg(format!("{name}:{}: {msg}", line_of(text, span.start)))
        };
        let m: ManifestFile = toml::from_str(text).map_err(|e| {
            let msg = e.message().trim().replace('\n', "; ");
            match e.span() {
                Some(s) => at(s, msg),
                None => CliError::Msg(format!("{name}: {msg}")),
            }
        })?;
        let abs = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        if let Some(b) = &m.backends
            && b.get_ref().is_empty()
        {
            return Err(at(b.span(), "`backends` is empty".into()));
        }
        if let Some(p) = &m.precisions
            && p.get_ref().is_empty()
        {
            return Err(at(p.span(), "`precisions` is empty".into()));
        }
        if let Some(s) = &m.seeds
            && s.get_ref().is_empty()
        {
            return Err(at(s.span(), "`seeds` is empty".into()));
        }
        let backends = m
            .backends
            .map(|b| b.into_inner())
            .unwrap_or_else(|| vec![BackendKind::Smoother]);
        let precisions = m
            .precisions
            .map(|p| p.into_inner())
            .unwrap_or_else(|| vec![Precision::F64]);
        let seeds_given = m.seeds.is_some();
        let seeds = m.seeds.map(|s| s.into_inner()).unwrap_or_else(|| vec![0]);
        if m.sequences.is_empty() {
            return Err(CliError::Msg(format!("{name}: `sequences` is empty")));
        }

        let mut sequences: Vec<Sequence> = Vec::new();
        for s in &m.sequences {
            let span = s.span();
            let spec = s.get_ref();
            let expanded: Vec<(String, Option<u64>, Source)> = match (&spec.dataset, &spec.simulate)
            {
                (Some(_), Some(_)) | (None, None) => {
                    return Err(at(
                        span,
                        "a sequence has either `dataset` or `simulate`".into(),
                    ));
                }
                (Some(d), None) => {
                    let n = match &spec.name {
                        Some(n) => n.clone(),
                        None => d
                            .file_name()
                            .map(|f| f.to_string_lossy().into_owned())
                            .unwrap_or_default(),
                    };
                    vec![(
                        n,
                        None,
                        Source::Dataset {
                            path: abs(d),
                            format: spec.format.clone(),
                        },
                    )]
                }
                (None, Some(sim)) => {
                    let Some(n) = &spec.name else {
                        return Err(at(span, "a `simulate` sequence needs a `name`".into()));
                    };
                    if spec.format.is_some() {
                        return Err(at(
                            span,
                            "`format` belongs inside `simulate` for a simulated sequence".into(),
                        ));
                    }
                    if let Some(d) = sim.duration
                        && !(d.is_finite() && d > 0.0)
                    {
                        return Err(at(span, format!("simulate.duration {d} must be > 0")));
                    }
                    let src = |seed| Source::Simulate {
                        format: sim.format,
                        duration: sim.duration,
                        seed,
                        args: sim.args.clone(),
                    };
                    match sim.seed {
                        Some(seed) => vec![(n.clone(), Some(seed), src(seed))],
                        None if seeds_given => seeds
                            .iter()
                            .map(|&seed| (format!("{n}-s{seed}"), Some(seed), src(seed)))
                            .collect(),
                        None => vec![(n.clone(), Some(seeds[0]), src(seeds[0]))],
                    }
                }
            };
            for (n, seed, source) in expanded {
                if !valid_name(&n) {
                    return Err(at(
                        span.clone(),
                        format!("sequence name '{n}': use letters, digits, '_', '-' and '.'"),
                    ));
                }
                if sequences.iter().any(|q| q.name == n) {
                    return Err(at(
                        span.clone(),
                        format!("sequence name '{n}' is used twice"),
                    ));
                }
                sequences.push(Sequence {
                    name: n,
                    seed,
                    source,
                    args: spec.args.clone(),
                });
            }
        }

        let mut options: Vec<(String, Vec<String>, Option<Vec<BackendKind>>)> = Vec::new();
        for o in &m.options {
            let spec = o.get_ref();
            if !valid_name(&spec.name) {
                return Err(at(
                    o.span(),
                    format!(
                        "option set name '{}': use letters, digits, '_', '-' and '.'",
                        spec.name
                    ),
                ));
            }
            if options.iter().any(|(n, ..)| *n == spec.name) {
                return Err(at(
                    o.span(),
                    format!("option set name '{}' is used twice", spec.name),
                ));
            }
            options.push((spec.name.clone(), spec.args.clone(), spec.backends.clone()));
        }
        if options.is_empty() {
            options.push(("default".into(), Vec::new(), None));
        }

        let mut runs = Vec::new();
        for (k, s) in sequences.iter().enumerate() {
            for &b in &backends {
                for &p in &precisions {
                    for (on, oa, ob) in &options {
                        if ob.as_ref().is_some_and(|v| !v.contains(&b)) {
                            continue;
                        }
                        runs.push(Run {
                            id: format!("{}__{}__{p}__{on}", s.name, backend_name(b)),
                            seq: k,
                            backend: b,
                            precision: p,
                            option: on.clone(),
                            option_args: oa.clone(),
                        });
                    }
                }
            }
        }
        if runs.is_empty() {
            return Err(CliError::Msg(format!(
                "{name}: no runs (no option set applies to the back ends)"
            )));
        }
        Ok(Plan {
            manifest: PathBuf::from(name),
            out: out.to_path_buf(),
            sequences,
            runs,
            config: m.config.as_deref().map(abs),
            args: m.args,
            slurm: m.slurm,
        })
    }

    /// Reads the manifest file; `out` must exist (it is made absolute).
    pub fn load(manifest: &Path, out: &Path) -> Result<Self, CliError> {
        let text = std::fs::read_to_string(manifest)
            .map_err(|e| CliError::Msg(format!("{}: {e}", manifest.display())))?;
        let abs_manifest = std::fs::canonicalize(manifest)
            .map_err(|e| CliError::Msg(format!("{}: {e}", manifest.display())))?;
        let base = abs_manifest
            .parent()
            .unwrap_or(Path::new("/"))
            .to_path_buf();
        let mut p = Self::parse(&text, &manifest.display().to_string(), &base, out)?;
        p.manifest = abs_manifest;
        Ok(p)
    }

    fn run_dir(&self, r: &Run) -> PathBuf {
        self.out.join("runs").join(&r.id)
    }

    fn report_path(&self, r: &Run) -> PathBuf {
        self.run_dir(r).join("report.json")
    }

    /// The dataset folder of sequence `k`.
    fn data_path(&self, k: usize) -> PathBuf {
        let s = &self.sequences[k];
        match &s.source {
            Source::Dataset { path, .. } => path.clone(),
            Source::Simulate { .. } => self.out.join("data").join(&s.name),
        }
    }

    /// The `rootvio run` arguments of run `r`.
    fn run_args(&self, r: &Run) -> Vec<String> {
        let s = &self.sequences[r.seq];
        let mut a: Vec<String> = vec![
            "run".into(),
            "--dataset".into(),
            self.data_path(r.seq).display().to_string(),
        ];
        if let Source::Dataset {
            format: Some(f), ..
        } = &s.source
        {
            a.extend(["--format".into(), f.clone()]);
        }
        a.extend([
            "--backend".into(),
            backend_name(r.backend).into(),
            "--precision".into(),
            r.precision.to_string(),
        ]);
        if let Some(c) = &self.config {
            a.extend(["--config".into(), c.display().to_string()]);
        }
        a.extend(self.args.iter().cloned());
        a.extend(s.args.iter().cloned());
        a.extend(r.option_args.iter().cloned());
        a.extend([
            "--report".into(),
            self.report_path(r).display().to_string(),
            "--quiet".into(),
        ]);
        a
    }
}

// ---------------------------------------------------------------------------------------------
// Running

/// A complete report (`partial: false`) parsed, or `None`.
fn complete_report(path: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    (v.get("partial") == Some(&serde_json::Value::Bool(false))).then_some(v)
}

/// What identifies a run's result: its `rootvio run` arguments, with the output folder as
/// `$OUT` (a moved output folder stays valid). Kept in `OUT/runs/<id>/args.json`.
fn run_key(plan: &Plan, r: &Run) -> String {
    let out = plan.out.display().to_string();
    let args: Vec<String> = plan
        .run_args(r)
        .iter()
        .map(|a| match a.strip_prefix(&out) {
            Some(rest) => format!("$OUT{rest}"),
            None => a.clone(),
        })
        .collect();
    serde_json::to_string(&args).unwrap_or_default()
}

/// A run's report is complete, but it was made with other arguments (the manifest changed).
fn is_stale(plan: &Plan, r: &Run) -> bool {
    let key = std::fs::read_to_string(plan.run_dir(r).join("args.json")).unwrap_or_default();
    key.trim_end() != run_key(plan, r)
}

/// Done: a complete report made with this run's arguments.
fn is_done(plan: &Plan, r: &Run) -> bool {
    complete_report(&plan.report_path(r)).is_some() && !is_stale(plan, r)
}

/// This executable's path, for the Slurm script (without the ` (deleted)` Linux appends when
/// the file was replaced, e.g. rebuilt, while it runs).
fn exe() -> Result<PathBuf, CliError> {
    let p = std::env::current_exe()
        .map_err(|e| CliError::Msg(format!("cannot find this executable: {e}")))?;
    let s = p.to_string_lossy();
    Ok(match s.strip_suffix(" (deleted)") {
        Some(t) => PathBuf::from(t),
        None => p,
    })
}

/// The program of the child runs: this very binary, also when its file was replaced meanwhile
/// (`/proc/self/exe` on Linux, resolved by the child to its parent's executable).
fn child_program() -> Result<PathBuf, CliError> {
    let own = Path::new("/proc/self/exe");
    if own.exists() {
        Ok(own.to_path_buf())
    } else {
        exe()
    }
}

/// The one-line error of a child: its last `rootvio: error:` line, else its exit status.
fn child_error(log: &str, status: std::process::ExitStatus) -> String {
    log.lines()
        .rev()
        .find_map(|l| l.strip_prefix("rootvio: error: "))
        .map(str::to_string)
        .unwrap_or_else(|| format!("exited with {status}"))
}

/// Runs `args` as a child of this binary, its output into `log`; `Err(one line)` on failure.
fn child(args: &[String], log: &Path) -> Result<(), String> {
    let f = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
    let f2 = f.try_clone().map_err(|e| e.to_string())?;
    let status = Command::new(child_program().map_err(|e| e.to_string())?)
        .args(args)
        .stdin(Stdio::null())
        .stdout(f)
        .stderr(f2)
        .status()
        .map_err(|e| format!("cannot start rootvio: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        Err(child_error(&text, status))
    }
}

/// Generates simulated sequence `k` into `OUT/data/<name>` unless it is there (the simulation
/// goes to a temporary folder renamed into place, so an existing folder is complete).
fn ensure_data(plan: &Plan, k: usize) -> Result<(), String> {
    let s = &plan.sequences[k];
    let Source::Simulate {
        format,
        duration,
        seed,
        args,
    } = &s.source
    else {
        return Ok(());
    };
    let dst = plan.data_path(k);
    if dst.exists() {
        return Ok(());
    }
    let data = plan.out.join("data");
    std::fs::create_dir_all(&data).map_err(|e| format!("{}: {e}", data.display()))?;
    let host = std::env::var("HOSTNAME").unwrap_or_default();
    let tmp = data.join(format!(".{}.tmp-{host}-{}", s.name, std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let mut a: Vec<String> = vec![
        "simulate".into(),
        "--out".into(),
        tmp.display().to_string(),
        "--format".into(),
        format.name().into(),
        "--seed".into(),
        seed.to_string(),
        "--quiet".into(),
    ];
    if let Some(d) = duration {
        a.extend(["--duration".into(), d.to_string()]);
    }
    a.extend(args.iter().cloned());
    let log = data.join(format!("{}.log", s.name));
    let r = child(&a, &log).map_err(|e| format!("simulate {}: {e}", s.name));
    if r.is_ok() && std::fs::rename(&tmp, &dst).is_ok() {
        return Ok(());
    }
    let _ = std::fs::remove_dir_all(&tmp);
    // another task may have generated it meanwhile
    if dst.exists() {
        Ok(())
    } else {
        r.and(Err(format!("{}: cannot rename into place", dst.display())))
    }
}

/// Runs `r` (its data generated first if needed); `Err(one line)` when it failed, also written
/// to `OUT/runs/<id>/error.txt`.
fn execute_run(plan: &Plan, r: &Run) -> Result<(), String> {
    let dir = plan.run_dir(r);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let err_file = dir.join("error.txt");
    let _ = std::fs::remove_file(&err_file);
    let args = plan.run_args(r);
    // an old report (stale, partial) must not survive a failed rerun
    let _ = std::fs::remove_file(plan.report_path(r));
    let res = ensure_data(plan, r.seq).and_then(|()| {
        std::fs::write(dir.join("args.json"), run_key(plan, r) + "\n")
            .map_err(|e| format!("{}: {e}", dir.display()))?;
        let mut cmd = String::from("rootvio");
        for a in &args {
            cmd.push(' ');
            cmd.push_str(&shell_quote(a));
        }
        let _ = std::fs::write(dir.join("cmd.txt"), cmd + "\n");
        child(&args, &dir.join("log.txt"))
    });
    let res = res.and_then(|()| {
        if is_done(plan, r) {
            Ok(())
        } else {
            Err("exited 0 but wrote no complete report".to_string())
        }
    });
    if let Err(e) = &res {
        let _ = std::fs::write(&err_file, format!("{e}\n"));
    }
    res
}

fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./=:+,@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

// ---------------------------------------------------------------------------------------------
// Tables

/// One row of the results table.
#[derive(Clone, Debug, Default)]
pub struct Row {
    /// Run id.
    pub id: String,
    /// Sequence name.
    pub sequence: String,
    /// Simulation seed.
    pub seed: Option<u64>,
    /// Back end.
    pub backend: String,
    /// Precision.
    pub precision: String,
    /// Option-set name.
    pub option: String,
    /// `ok`, `failed`, `stale` (made with other arguments) or `missing`.
    pub status: String,
    /// Frames and estimates.
    pub frames: Option<u64>,
    pub estimates: Option<u64>,
    /// ATE position and orientation RMSE.
    pub ate_m: Option<f64>,
    pub ate_deg: Option<f64>,
    /// RPE over one frame: translation and rotation RMSE.
    pub rpe_m: Option<f64>,
    pub rpe_deg: Option<f64>,
    /// RPE over segments: mean translation error / length, %.
    pub rpe_seg_pct: Option<f64>,
    /// Mean position and orientation NEES (ideal 3).
    pub nees_pos: Option<f64>,
    pub nees_ori: Option<f64>,
    /// Back end ms per frame, median and mean; front end median (image datasets).
    pub ms_median: Option<f64>,
    pub ms_mean: Option<f64>,
    pub fe_ms_median: Option<f64>,
    /// Real-time factor and wall time.
    pub rtf: Option<f64>,
    pub wall_s: Option<f64>,
    /// One-line error of a failed run.
    pub error: String,
}

fn row(plan: &Plan, r: &Run) -> Row {
    let s = &plan.sequences[r.seq];
    let mut row = Row {
        id: r.id.clone(),
        sequence: s.name.clone(),
        seed: s.seed,
        backend: backend_name(r.backend).into(),
        precision: r.precision.to_string(),
        option: r.option.clone(),
        ..Row::default()
    };
    let report = complete_report(&plan.report_path(r));
    if report.is_some() && is_stale(plan, r) {
        row.status = "stale".into();
        row.error = "the manifest changed since this run; run the batch again".into();
        return row;
    }
    let Some(v) = report else {
        let err = std::fs::read_to_string(plan.run_dir(r).join("error.txt")).ok();
        match err {
            Some(e) => {
                row.status = "failed".into();
                row.error = e.lines().next().unwrap_or("").to_string();
            }
            None => row.status = "missing".into(),
        }
        return row;
    };
    let f = |p: &str| v.pointer(p).and_then(serde_json::Value::as_f64);
    row.status = "ok".into();
    row.frames = v["frames"].as_u64();
    row.estimates = v["estimates"].as_u64();
    row.ate_m = f("/ate/rmse_m");
    row.ate_deg = f("/ate/rmse_deg");
    row.rpe_m = f("/rpe/frames/0/trans_m/rmse");
    row.rpe_deg = f("/rpe/frames/0/rot_deg/rmse");
    row.rpe_seg_pct = v
        .pointer("/rpe/segments")
        .and_then(|s| s.as_array())
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.iter()
                .filter_map(|x| x["trans_pct"].as_f64())
                .sum::<f64>()
                / s.len() as f64
        });
    row.nees_pos = f("/nees/pos");
    row.nees_ori = f("/nees/ori");
    row.ms_median = f("/timing/backend_ms_per_frame/median");
    row.ms_mean = f("/timing/backend_ms_per_frame/mean");
    row.fe_ms_median = f("/timing/frontend_ms_per_frame/median");
    row.rtf = f("/real_time_factor");
    row.wall_s = f("/timing/wall_s");
    if let Some(e) = v["eval_error"].as_str() {
        row.error = e.to_string();
    }
    row
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

fn int(v: Option<u64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "–".into())
}

/// The results CSV, one row per run.
pub fn results_csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "id,sequence,seed,backend,precision,options,status,frames,estimates,ate_rmse_m,ate_rmse_deg,\
         rpe1_trans_rmse_m,rpe1_rot_rmse_deg,rpe_seg_trans_pct,nees_pos,nees_ori,backend_ms_median,\
         backend_ms_mean,frontend_ms_median,real_time_factor,wall_s,error\n",
    );
    for r in rows {
        let fields = [
            r.id.clone(),
            r.sequence.clone(),
            int(r.seed),
            r.backend.clone(),
            r.precision.clone(),
            r.option.clone(),
            r.status.clone(),
            int(r.frames),
            int(r.estimates),
            num(r.ate_m),
            num(r.ate_deg),
            num(r.rpe_m),
            num(r.rpe_deg),
            num(r.rpe_seg_pct),
            num(r.nees_pos),
            num(r.nees_ori),
            num(r.ms_median),
            num(r.ms_mean),
            num(r.fe_ms_median),
            num(r.rtf),
            num(r.wall_s),
            r.error.clone(),
        ];
        let line: Vec<String> = fields.iter().map(|f| csv_field(f)).collect();
        s.push_str(&line.join(","));
        s.push('\n');
    }
    s
}

/// Mean, median and worst of one metric over the sequences of a configuration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Agg {
    pub mean: f64,
    pub median: f64,
    pub worst: f64,
}

/// How a metric's worst value is chosen.
#[derive(Clone, Copy)]
enum Worst {
    Max,
    Min,
    /// Farthest from 3 in ratio (NEES of 3 DoF).
    FromThree,
}

fn agg(v: &[f64], w: Worst) -> Option<Agg> {
    // mean and median as the run report computes them
    let stats = backend::report::MsStats::of(v);
    let worst = match w {
        Worst::Max => v.iter().copied().max_by(f64::total_cmp)?,
        Worst::Min => v.iter().copied().min_by(f64::total_cmp)?,
        Worst::FromThree => {
            let d = |x: f64| (x / 3.0).ln().abs();
            v.iter().copied().max_by(|a, b| d(*a).total_cmp(&d(*b)))?
        }
    };
    Some(Agg {
        mean: stats.mean,
        median: stats.median,
        worst,
    })
}

/// One row of the summary: a configuration over its sequences.
#[derive(Clone, Debug, Default)]
pub struct SummaryRow {
    pub backend: String,
    pub precision: String,
    pub option: String,
    /// Runs, and how many of them are ok.
    pub runs: usize,
    pub ok: usize,
    pub ate_m: Option<Agg>,
    pub rpe_m: Option<Agg>,
    pub nees_pos: Option<Agg>,
    pub nees_ori: Option<Agg>,
    pub ms_median: Option<Agg>,
    pub rtf: Option<Agg>,
}

/// Per configuration (back end, precision, option set), in first-appearance order.
pub fn summarize(rows: &[Row]) -> Vec<SummaryRow> {
    let mut keys: Vec<(String, String, String)> = Vec::new();
    for r in rows {
        let k = (r.backend.clone(), r.precision.clone(), r.option.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(b, p, o)| {
            let mine: Vec<&Row> = rows
                .iter()
                .filter(|r| r.backend == b && r.precision == p && r.option == o)
                .collect();
            let ok: Vec<&&Row> = mine.iter().filter(|r| r.status == "ok").collect();
            let col = |f: fn(&Row) -> Option<f64>, w| {
                agg(&ok.iter().filter_map(|r| f(r)).collect::<Vec<_>>(), w)
            };
            SummaryRow {
                runs: mine.len(),
                ok: ok.len(),
                ate_m: col(|r| r.ate_m, Worst::Max),
                rpe_m: col(|r| r.rpe_m, Worst::Max),
                nees_pos: col(|r| r.nees_pos, Worst::FromThree),
                nees_ori: col(|r| r.nees_ori, Worst::FromThree),
                ms_median: col(|r| r.ms_median, Worst::Max),
                rtf: col(|r| r.rtf, Worst::Min),
                backend: b,
                precision: p,
                option: o,
            }
        })
        .collect()
}

/// The summary CSV.
pub fn summary_csv(s: &[SummaryRow]) -> String {
    let metrics = [
        "ate_rmse_m",
        "rpe1_trans_rmse_m",
        "nees_pos",
        "nees_ori",
        "backend_ms_median",
        "real_time_factor",
    ];
    let mut out = String::from("backend,precision,options,runs,ok");
    for m in metrics {
        out.push_str(&format!(",{m}_mean,{m}_median,{m}_worst"));
    }
    out.push('\n');
    for r in s {
        out.push_str(&format!(
            "{},{},{},{},{}",
            r.backend, r.precision, r.option, r.runs, r.ok
        ));
        for a in [r.ate_m, r.rpe_m, r.nees_pos, r.nees_ori, r.ms_median, r.rtf] {
            out.push_str(&format!(
                ",{},{},{}",
                num(a.map(|a| a.mean)),
                num(a.map(|a| a.median)),
                num(a.map(|a| a.worst))
            ));
        }
        out.push('\n');
    }
    out
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|")
}

/// The Markdown tables: the runs, then the summary.
pub fn results_md(rows: &[Row], s: &[SummaryRow]) -> String {
    let mut out = String::from(
        "## Runs\n\n| sequence | seed | backend | precision | options | status | ATE [m] | ATE [deg] | \
         RPE Δ1 [mm] | NEES pos | NEES ori | ms/frame (median) | FE ms/frame | RTF |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let status = if r.status == "failed" {
            format!("failed: {}", md_escape(&r.error))
        } else {
            r.status.clone()
        };
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.sequence,
            r.seed.map(|s| s.to_string()).unwrap_or_else(|| "–".into()),
            r.backend,
            r.precision,
            r.option,
            status,
            fmt(r.ate_m, 3),
            fmt(r.ate_deg, 2),
            fmt(r.rpe_m.map(|m| m * 1e3), 2),
            fmt(r.nees_pos, 2),
            fmt(r.nees_ori, 2),
            fmt(r.ms_median, 2),
            fmt(r.fe_ms_median, 2),
            fmt(r.rtf, 1),
        ));
    }
    out.push_str(
        "\n## Summary per configuration (mean / median / worst over the sequences)\n\n\
         | backend | precision | options | ok | ATE [m] | RPE Δ1 [mm] | NEES pos | NEES ori | \
         ms/frame | RTF |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let three = |a: Option<Agg>, d: usize, k: f64| match a {
        Some(a) => format!(
            "{:.d$} / {:.d$} / {:.d$}",
            a.mean * k,
            a.median * k,
            a.worst * k
        ),
        None => "–".into(),
    };
    for r in s {
        out.push_str(&format!(
            "| {} | {} | {} | {}/{} | {} | {} | {} | {} | {} | {} |\n",
            r.backend,
            r.precision,
            r.option,
            r.ok,
            r.runs,
            three(r.ate_m, 3, 1.0),
            three(r.rpe_m, 2, 1e3),
            three(r.nees_pos, 2, 1.0),
            three(r.nees_ori, 2, 1.0),
            three(r.ms_median, 2, 1.0),
            three(r.rtf, 1, 1.0),
        ));
    }
    out.push_str(
        "\nWorst: the largest ATE, RPE and ms/frame, the smallest real-time factor, the NEES \
         farthest from 3 (in ratio). Timings of runs that ran concurrently share the machine.\n",
    );
    out
}

fn write_atomic(path: &Path, text: &str) -> Result<(), CliError> {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(name);
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| CliError::Msg(format!("{}: {e}", path.display())))
}

/// Writes the three tables; returns the rows and the Markdown.
fn collect(plan: &Plan) -> Result<(Vec<Row>, String), CliError> {
    let rows: Vec<Row> = plan.runs.iter().map(|r| row(plan, r)).collect();
    let s = summarize(&rows);
    let md = results_md(&rows, &s);
    write_atomic(&plan.out.join("results.csv"), &results_csv(&rows))?;
    write_atomic(&plan.out.join("summary.csv"), &summary_csv(&s))?;
    write_atomic(&plan.out.join("results.md"), &md)?;
    Ok((rows, md))
}

// ---------------------------------------------------------------------------------------------
// Slurm

/// The `sbatch` script of the job array: one task per run of `plan`.
pub fn slurm_script(plan: &Plan, exe: &Path, logs: &Path, jobs: Option<usize>) -> String {
    let n = plan.runs.len();
    let sl = &plan.slurm;
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!(
        "#SBATCH --job-name={}\n",
        sl.job_name.as_deref().unwrap_or("rootvio-batch")
    ));
    let limit = jobs.map(|j| format!("%{j}")).unwrap_or_default();
    s.push_str(&format!("#SBATCH --array=0-{}{limit}\n", n - 1));
    s.push_str(&format!("#SBATCH --output={}/%A_%a.out\n", logs.display()));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!(
        "#SBATCH --cpus-per-task={}\n",
        sl.cpus_per_task.unwrap_or(1)
    ));
    if let Some(p) = &sl.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &sl.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(m) = &sl.mem {
        s.push_str(&format!("#SBATCH --mem={m}\n"));
    }
    for e in &sl.extra {
        s.push_str(&format!("#SBATCH {e}\n"));
    }
    s.push_str(&format!(
        "# {n} runs of {}; a finished run is skipped, so resubmitting resumes.\n\
         # Afterwards: {} batch {} --out {} --collect\n",
        plan.manifest.display(),
        shell_quote(&exe.display().to_string()),
        shell_quote(&plan.manifest.display().to_string()),
        shell_quote(&plan.out.display().to_string()),
    ));
    s.push_str(&format!(
        "exec {} batch {} --out {} --task \"$SLURM_ARRAY_TASK_ID\"\n",
        shell_quote(&exe.display().to_string()),
        shell_quote(&plan.manifest.display().to_string()),
        shell_quote(&plan.out.display().to_string()),
    ));
    s
}

// ---------------------------------------------------------------------------------------------

pub fn execute(a: BatchArgs) -> Result<(), CliError> {
    // the manifest first: its errors come before anything is created
    Plan::load(&a.manifest, &a.out)?;
    std::fs::create_dir_all(a.out.join("runs"))
        .map_err(|e| CliError::Msg(format!("{}: {e}", a.out.display())))?;
    let out = std::fs::canonicalize(&a.out)
        .map_err(|e| CliError::Msg(format!("{}: {e}", a.out.display())))?;
    let plan = Plan::load(&a.manifest, &out)?;
    let n = plan.runs.len();

    if a.list {
        for (k, r) in plan.runs.iter().enumerate() {
            let st = row(&plan, r).status;
            outln!("{k}\t{}\t{st}", r.id);
        }
        return Ok(());
    }
    if a.collect {
        let (rows, md) = collect(&plan)?;
        let ok = rows.iter().filter(|r| r.status == "ok").count();
        out!("{md}");
        let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
        let stale = match count("stale") {
            0 => String::new(),
            k => format!(", {k} stale (the manifest changed)"),
        };
        outln!(
            "collected {n} runs: {ok} ok, {} failed, {} missing{stale}; tables in {}",
            count("failed"),
            count("missing"),
            out.display()
        );
        return Ok(());
    }
    if let Some(dir) = &a.slurm {
        let logs = dir.join("logs");
        std::fs::create_dir_all(&logs)
            .map_err(|e| CliError::Msg(format!("{}: {e}", logs.display())))?;
        let logs = std::fs::canonicalize(&logs).map_err(CliError::msg)?;
        if a.jobs == Some(0) {
            return Err(CliError::Msg("--jobs must be at least 1".into()));
        }
        let script = slurm_script(&plan, &exe()?, &logs, a.jobs);
        let path = dir.join("rootvio-batch.sbatch");
        write_atomic(&path, &script)?;
        let done = plan.runs.iter().filter(|r| is_done(&plan, r)).count();
        outln!(
            "wrote {} (array 0-{}: {n} runs, {done} done already)",
            path.display(),
            n - 1
        );
        outln!("submit: sbatch {}", path.display());
        outln!(
            "then:   rootvio batch {} --out {} --collect",
            a.manifest.display(),
            a.out.display()
        );
        return Ok(());
    }
    if let Some(k) = a.task {
        let Some(r) = plan.runs.get(k) else {
            return Err(CliError::Msg(format!(
                "--task {k}: the batch has {n} runs (0-{})",
                n - 1
            )));
        };
        if is_done(&plan, r) {
            outln!("run {k} ({}): done already", r.id);
            return Ok(());
        }
        let t0 = std::time::Instant::now();
        return match execute_run(&plan, r) {
            Ok(()) => {
                outln!(
                    "run {k} ({}): ok in {:.1} s",
                    r.id,
                    t0.elapsed().as_secs_f64()
                );
                Ok(())
            }
            Err(e) => Err(CliError::Msg(format!("run {k} ({}): {e}", r.id))),
        };
    }

    // local: a bounded pool of children
    let jobs = a.jobs.unwrap_or(1);
    if jobs == 0 {
        return Err(CliError::Msg("--jobs must be at least 1".into()));
    }
    let todo: Vec<usize> = (0..n).filter(|&k| !is_done(&plan, &plan.runs[k])).collect();
    outln!(
        "batch {}: {n} runs, {} done, {} to run ({jobs} at a time)",
        a.manifest.display(),
        n - todo.len(),
        todo.len()
    );
    let t0 = std::time::Instant::now();
    // the simulated sequences the remaining runs need, then the runs
    let mut sims: Vec<usize> = todo.iter().map(|&k| plan.runs[k].seq).collect();
    sims.retain(|&s| {
        matches!(plan.sequences[s].source, Source::Simulate { .. }) && !plan.data_path(s).exists()
    });
    sims.sort_unstable();
    sims.dedup();
    let sim_errors: Mutex<Vec<(usize, String)>> = Mutex::new(Vec::new());
    pool(jobs, sims.len(), |i| {
        let s = sims[i];
        if !a.quiet {
            outln!("simulating {}", plan.sequences[s].name);
        }
        if let Err(e) = ensure_data(&plan, s) {
            sim_errors.lock().expect("no panics").push((s, e));
        }
    });
    let done = AtomicUsize::new(0);
    let failed = AtomicUsize::new(0);
    let out_lock = Mutex::new(());
    pool(jobs, todo.len(), |i| {
        let k = todo[i];
        let r = &plan.runs[k];
        let t = std::time::Instant::now();
        // a sequence that could not be simulated fails its runs without retrying
        let sim_error = sim_errors
            .lock()
            .expect("no panics")
            .iter()
            .find(|(s, _)| *s == r.seq)
            .map(|(_, e)| e.clone());
        let res = match sim_error {
            Some(e) => {
                let dir = plan.run_dir(r);
                let _ = std::fs::create_dir_all(&dir);
                let _ = std::fs::write(dir.join("error.txt"), format!("{e}\n"));
                Err(e)
            }
            None => execute_run(&plan, r),
        };
        let m = done.fetch_add(1, Ordering::Relaxed) + 1;
        if res.is_err() {
            failed.fetch_add(1, Ordering::Relaxed);
        }
        if !a.quiet {
            let _g = out_lock.lock();
            let what = match &res {
                Ok(()) => {
                    let rw = row(&plan, r);
                    format!(
                        "ok, ATE {} m, {} ms/frame",
                        fmt(rw.ate_m, 3),
                        fmt(rw.ms_median, 2)
                    )
                }
                Err(e) => format!("FAILED: {e}"),
            };
            outln!(
                "[{m}/{}] {k} {}: {what} ({:.1} s)",
                todo.len(),
                r.id,
                t.elapsed().as_secs_f64()
            );
            let _ = std::io::stdout().flush();
        }
    });
    let (rows, md) = collect(&plan)?;
    if !a.quiet {
        out!("\n{md}\n");
    }
    let nf = rows.iter().filter(|r| r.status != "ok").count();
    outln!(
        "batch done in {:.1} s: {} ok, {nf} failed; tables in {}",
        t0.elapsed().as_secs_f64(),
        n - nf,
        out.display()
    );
    if nf > 0 {
        return Err(CliError::Msg(format!(
            "{nf} of {n} runs failed (see {})",
            out.join("results.md").display()
        )));
    }
    Ok(())
}

/// Calls `f(0..n)` on `jobs` threads, each taking the next index.
fn pool(jobs: usize, n: usize, f: impl Fn(usize) + Sync) {
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..jobs.min(n) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    f(i);
                }
            });
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Plan, CliError> {
        Plan::parse(text, "m.toml", Path::new("/base"), Path::new("/out"))
    }

    #[test]
    fn manifest_expands_in_order() {
        let p = parse(
            r#"
backends = ["smoother", "filter"]
precisions = ["f32", "f64"]
seeds = [1, 2]
args = ["--threads", "1"]
sequences = [
  { dataset = "data/seq_a" },
  { name = "sim", simulate = { format = "stream", duration = 5 } },
  { name = "fixed", simulate = { format = "euroc", duration = 3, seed = 7 } },
]
options = [
  { name = "default" },
  { name = "sc", args = ["--opt", "sc"], backends = ["smoother"] },
]
"#,
        )
        .unwrap();
        let names: Vec<&str> = p.sequences.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["seq_a", "sim-s1", "sim-s2", "fixed"]);
        assert_eq!(p.sequences[2].seed, Some(2));
        assert_eq!(p.sequences[3].seed, Some(7));
        // per sequence: smoother × 2 precisions × 2 options + filter × 2 precisions × 1
        assert_eq!(p.runs.len(), 4 * 6);
        assert_eq!(p.runs[0].id, "seq_a__smoother__f32__default");
        assert_eq!(p.runs[1].id, "seq_a__smoother__f32__sc");
        assert_eq!(p.runs[4].id, "seq_a__filter__f32__default");
        let a = p.run_args(&p.runs[1]);
        assert_eq!(a[..3], ["run", "--dataset", "/base/data/seq_a"]);
        let joined = a.join(" ");
        assert!(
            joined.contains("--backend smoother --precision f32 --threads 1 --opt sc --report /out/runs/seq_a__smoother__f32__sc/report.json --quiet"),
            "{joined}"
        );
        let a = p.run_args(&p.runs[6]);
        assert_eq!(a[2], "/out/data/sim-s1");
    }

    #[test]
    fn manifest_errors_name_file_and_line() {
        let e = |t: &str| {
            let m = parse(t).unwrap_err().to_string();
            assert_eq!(m.lines().count(), 1, "{m}");
            m
        };
        let m = e(
            "backends = [\"smoother\"]\nsequences = [{ dataset = \"a\" }]\nprecision = [\"f32\"]\n",
        );
        assert!(m.starts_with("m.toml:3: unknown field `precision`"), "{m}");
        let m = e(
            "sequences = [\n  { dataset = \"a\" },\n  { dataset = \"b\", simulate = { format = \"stream\" } },\n]\n",
        );
        assert!(m.starts_with("m.toml:3: ") && m.contains("either"), "{m}");
        let m = e("sequences = [{ dataset = \"a\" }]\nbackends = [\"kalman\"]\n");
        assert!(m.starts_with("m.toml:2: ") && m.contains("kalman"), "{m}");
        let m = e("sequences = [{ dataset = \"x/a\" }, { dataset = \"y/a\" }]\n");
        assert!(m.contains("'a' is used twice"), "{m}");
        let m = e("sequences = [{ dataset = \"a\" }]\n\nprecisions = []\n");
        assert!(m.starts_with("m.toml:3: `precisions` is empty"), "{m}");
        let m = e("sequences = [{ dataset = \"a\" }]\noptions = [{ name = \"a b\" }]\n");
        assert!(m.starts_with("m.toml:2: option set name 'a b'"), "{m}");
        let m = e("sequences = [{ simulate = { format = \"stream\" } }]\n");
        assert!(m.contains("needs a `name`"), "{m}");
        let m = e("sequences = [\n{ dataset = \"a\" }\n");
        assert!(m.starts_with("m.toml:"), "{m}");
    }

    #[test]
    fn example_manifest_parses() {
        let p = parse(include_str!("../../../datasets/batch/example.toml")).unwrap();
        let names: Vec<&str> = p.sequences.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["room_stream-s1", "room_stream-s2", "room_images"]);
        // smoother × 2 precisions × 2 option sets + filter × 2 precisions, per sequence
        assert_eq!(p.runs.len(), 3 * 6);
        assert_eq!(p.slurm.time.as_deref(), Some("00:30:00"));
        let s = slurm_script(&p, Path::new("/bin/rootvio"), Path::new("/logs"), None);
        assert!(
            s.contains("\n#SBATCH --array=0-17\n#SBATCH --output=/logs/%A_%a.out\n"),
            "{s}"
        );
        assert!(s.contains("--task \"$SLURM_ARRAY_TASK_ID\""), "{s}");
    }

    #[test]
    fn summary_mean_median_worst() {
        let mk = |seq: &str, b: &str, ate: f64, nees: f64, rtf: f64| Row {
            sequence: seq.into(),
            backend: b.into(),
            precision: "f64".into(),
            option: "default".into(),
            status: "ok".into(),
            ate_m: Some(ate),
            nees_pos: Some(nees),
            rtf: Some(rtf),
            ..Row::default()
        };
        let mut rows = vec![
            mk("a", "filter", 0.1, 2.0, 10.0),
            mk("b", "filter", 0.3, 12.0, 5.0),
            mk("c", "filter", 0.2, 4.0, 20.0),
            mk("a", "smoother", 1.0, 3.0, 1.0),
        ];
        rows.push(Row {
            sequence: "b".into(),
            backend: "smoother".into(),
            precision: "f64".into(),
            option: "default".into(),
            status: "failed".into(),
            error: "boom, with a comma".into(),
            ..Row::default()
        });
        let s = summarize(&rows);
        assert_eq!(s.len(), 2);
        assert_eq!(
            (s[0].backend.as_str(), s[0].runs, s[0].ok),
            ("filter", 3, 3)
        );
        let a = s[0].ate_m.unwrap();
        assert!((a.mean - 0.2).abs() < 1e-12 && a.median == 0.2 && a.worst == 0.3);
        assert_eq!(s[0].nees_pos.unwrap().worst, 12.0);
        assert_eq!(s[0].rtf.unwrap().worst, 5.0);
        assert_eq!((s[1].runs, s[1].ok), (2, 1));
        let csv = results_csv(&rows);
        assert!(
            csv.lines()
                .last()
                .unwrap()
                .ends_with(",\"boom, with a comma\""),
            "{csv}"
        );
        let sc = summary_csv(&s);
        assert_eq!(sc.lines().count(), 3);
        assert!(
            sc.lines()
                .nth(1)
                .unwrap()
                .starts_with("filter,f64,default,3,3,0.2"),
            "{sc}"
        );
    }
}
