//! Reports: profiles.json ([`profiles`]), the terminal dashboard
//! ([`mod@dashboard`]), the run's figures ([`plot`]) and the sweep's Fig. 2
//! ([`scalings`]): pure functions from an [`crate::analysis::Report`] to
//! strings or JSON values; writing them out is the binary's business, through
//! [`write_atomic`], so that a reader (or a kill) never sees a half-written
//! output file.

pub mod dashboard;
pub mod plot;
pub mod profiles;
pub mod scalings;

pub use dashboard::{dashboard, log_line};
pub use profiles::profiles_json;

use std::io::Write;
use std::path::{Path, PathBuf};

/// An output file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("writing {}: {error}", path.display())]
pub struct WriteError {
    /// The file.
    pub path: PathBuf,
    /// The I/O error.
    pub error: std::io::Error,
}

/// Replaces the file at `path` with `bytes` atomically: writes them to a
/// temporary file in the same directory (`.<name>.tmp-<pid>`), syncs it and
/// renames it over `path` (atomic on POSIX), so that `path` always holds
/// either its previous content or the new one, never a truncated mix, even
/// if the process is killed meanwhile. The temporary file is removed on an
/// error. Errors name `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let fail = |error| WriteError {
        path: path.to_path_buf(),
        error,
    };
    let Some(name) = path.file_name() else {
        return Err(fail(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a file name",
        )));
    };
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let r = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = r {
        let _ = std::fs::remove_file(&tmp);
        return Err(fail(e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::write_atomic;

    fn dir(name: &str) -> std::path::PathBuf {
        crate::test_dir::scratch(&format!("report-{name}"))
    }

    /// Regression: the outputs were rewritten in place (`std::fs::write`
    /// truncates the file first), so a kill mid-write left a truncated
    /// profiles.json. The replacement must be a new file renamed over the
    /// old one: a hard link to the old file still sees the old content whole.
    #[test]
    fn write_atomic_replaces_the_file_without_rewriting_it_in_place() {
        let d = dir("atomic");
        let p = d.join("profiles.json");
        std::fs::write(&p, "old, good content").unwrap();
        let link = d.join("old-copy");
        std::fs::hard_link(&p, &link).unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(
            std::fs::read_to_string(&link).unwrap(),
            "old, good content",
            "the old file was truncated and rewritten in place"
        );
        let left: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.contains(".tmp"))
            .collect();
        assert!(left.is_empty(), "temporary files left: {left:?}");
        // A failed write names the file and leaves no temporary file.
        let missing = d.join("no-such-dir").join("report.json");
        let e = format!("{:#}", write_atomic(&missing, b"x").unwrap_err());
        assert!(e.contains(&missing.display().to_string()), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
