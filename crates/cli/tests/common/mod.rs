//! Helpers shared by the CLI's integration tests (each test file uses its own subset).
#![allow(dead_code)]

use std::process::{Command, Output};

/// Runs the built `rootvio` with `args` and waits for it.
pub fn rootvio(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rootvio"))
        .args(args)
        .output()
        .expect("spawn rootvio")
}

/// The run's standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The run's standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Asserts the run succeeded, with its standard error in the message.
#[track_caller]
pub fn ok(o: &Output, what: &str) {
    assert!(o.status.success(), "{what}: {}", stderr(o));
}
