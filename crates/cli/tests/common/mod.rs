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

/// `rootvio simulate --out DIR --format FORMAT --duration SECS --quiet`, which must succeed.
#[track_caller]
pub fn simulate(dir: &std::path::Path, format: &str, secs: &str) {
    let o = rootvio(&[
        "simulate",
        "--out",
        dir.to_str().unwrap(),
        "--format",
        format,
        "--duration",
        secs,
        "--quiet",
    ]);
    ok(&o, &format!("simulate {format}"));
}

/// Copies the folder `from` to `to`, recursively.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}
