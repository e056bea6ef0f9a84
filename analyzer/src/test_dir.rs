//! The unit tests' scratch directories (one copy for every module's tests).

use std::path::PathBuf;

/// An empty directory for the test `name` of this process, under the
/// system's temporary directory (emptied if an earlier run left it).
pub(crate) fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grainflow-unit-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
