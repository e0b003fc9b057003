//! The `rootvio` command line. Each subcommand lives in its own module with its clap
//! `Args` struct and an `execute` function; errors become one line on stderr and exit code 2.

use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::process::ExitCode;

/// `println!` that ignores a closed stdout (`rootvio run … | head`): the run goes on and
/// writes its files, where `println!` would panic on the broken pipe and lose them.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `print!` that ignores a closed stdout (see `outln!`).
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

pub mod cmd_batch;
pub mod cmd_corrupt;
pub mod cmd_eval;
pub mod cmd_info;
pub mod cmd_run;
pub mod cmd_simulate;
pub mod mcap_out;
pub mod progress;
pub mod run_config;

/// rootvio: square-root visual(-inertial) odometry.
#[derive(Parser, Debug)]
#[command(name = "rootvio", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run odometry on a dataset (EuRoC/TUM-VI, KITTI, MCAP, measurement stream).
    Run(cmd_run::RunArgs),
    /// Simulate a dataset (IMU, features or rendered images) with ground truth.
    Simulate(cmd_simulate::SimulateArgs),
    /// Evaluate an estimated trajectory against ground truth (ATE, RPE, NEES).
    Eval(cmd_eval::EvalArgs),
    /// Describe and validate a dataset.
    Info(cmd_info::InfoArgs),
    /// Run a batch (sequences × back ends × precisions × options × seeds) into one table,
    /// locally in parallel or as a Slurm job array.
    Batch(cmd_batch::BatchArgs),
    /// Copy a simulated dataset and inject one fault (tests of fault handling).
    #[command(hide = true)]
    Corrupt(cmd_corrupt::CorruptArgs),
}

/// `--format auto|NAME` and the like: `None` for `auto`, else the library type's own
/// [`FromStr`](std::str::FromStr), so each choice is spelled once, where it is defined.
pub fn auto_or<T: std::str::FromStr<Err = String>>(s: &str) -> Result<Option<T>, String> {
    if s == "auto" {
        Ok(None)
    } else {
        s.parse().map(Some)
    }
}

/// A user-facing failure: one line, exit code 2.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// The requested feature does not exist yet.
    #[error("'{0}' is not available yet in this version of rootvio")]
    NotAvailable(&'static str),
    /// Any other failure, already phrased for the user.
    #[error("{0}")]
    Msg(String),
    /// Stopped by Ctrl-C after writing what it had (exit code 130, as shells report SIGINT).
    #[error("interrupted: {0}")]
    Interrupted(String),
}

impl CliError {
    /// Wraps any displayable error.
    pub fn msg(e: impl std::fmt::Display) -> Self {
        CliError::Msg(e.to_string())
    }
}

/// Parses arguments and runs the chosen subcommand.
pub fn main_entry<I: IntoIterator<Item = OsString>>(args: I) -> ExitCode {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let res = match cli.command {
        Command::Run(a) => cmd_run::execute(a),
        Command::Simulate(a) => cmd_simulate::execute(a),
        Command::Eval(a) => cmd_eval::execute(a),
        Command::Info(a) => cmd_info::execute(a),
        Command::Batch(a) => cmd_batch::execute(a),
        Command::Corrupt(a) => cmd_corrupt::execute(a),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ CliError::Interrupted(_)) => {
            eprintln!("rootvio: {e}");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("rootvio: error: {e}");
            ExitCode::from(2)
        }
    }
}
