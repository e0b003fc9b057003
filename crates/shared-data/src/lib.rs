//! Test helper for the real excerpts in `../shared/data` (beside the workspace root).
//!
//! Tests call [`path`] (or [`root`]). When the data root is absent the test is skipped (a note on
//! stderr, the helper returns `None`), unless `ROOTVIO_REQUIRE_DATA=1` is set (as in `.ci/run`):
//! then it fails. When the root is present, a missing file or folder below it always fails.
//! `ROOTVIO_SHARED_DATA=DIR` points the root elsewhere (e.g. to check that the tests fail).
//! No dependencies, so every crate can take it as a dev-dependency without a cycle.
//!
//! It also holds the fixtures typed once for the tests of several crates: [`cameras`].

pub mod cameras;

use std::path::{Path, PathBuf};

/// Set to `1` to make a missing data root a failure instead of a skip.
pub const REQUIRE_VAR: &str = "ROOTVIO_REQUIRE_DATA";
/// Overrides the data root (default `../shared/data` beside the workspace root).
pub const ROOT_VAR: &str = "ROOTVIO_SHARED_DATA";

/// Whether `ROOTVIO_REQUIRE_DATA=1`.
pub fn required() -> bool {
    std::env::var(REQUIRE_VAR).is_ok_and(|v| v == "1")
}

/// The data root's location, whether or not it exists.
pub fn root_path() -> PathBuf {
    match std::env::var_os(ROOT_VAR) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

/// The data root, or `None` (skip, with a note) when it is absent; panics instead when
/// `ROOTVIO_REQUIRE_DATA=1`.
#[track_caller]
pub fn root() -> Option<PathBuf> {
    let r = root_path();
    if r.is_dir() {
        return Some(r);
    }
    assert!(
        !required(),
        "shared data root {} not found and {REQUIRE_VAR}=1 (set {ROOT_VAR} or provide ../shared/data)",
        r.display()
    );
    eprintln!(
        "skipped: shared data root {} not found (set {REQUIRE_VAR}=1 to fail instead)",
        r.display()
    );
    None
}

/// `rel` (a file or folder) under the data root; `None` (skip) only as for [`root`]. When the
/// root is present and `rel` is not, panics: a missing excerpt is a failure, not a skip.
#[track_caller]
pub fn path(rel: &str) -> Option<PathBuf> {
    let p = root()?.join(rel);
    assert!(
        p.exists(),
        "{} missing from the shared data (root present)",
        p.display()
    );
    Some(p)
}
