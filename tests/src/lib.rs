//! Helpers for the cross-crate integration tests in `tests/tests/`.

use std::path::PathBuf;

/// `../shared/data` relative to the workspace root, if present (CI has it; a user's clone may
/// not); `None` is a skip, or a failure with `ROOTVIO_REQUIRE_DATA=1` (see [`shared_data::root`]).
#[track_caller]
pub fn shared_data() -> Option<PathBuf> {
    shared_data::root()
}
pub mod mutate;
