//! The file container of checkpoints (the simulator's and the analyzer's):
//! a magic string of 16 bytes, a little-endian `u32` header length, the
//! header, the body, and a little-endian CRC-32 of everything before it.
//! The header and body are the writer's own encoding (postcard): this
//! module only frames and checks them, and writes files atomically.
//!
//! [`write_atomic`] writes beside the final name, syncs, renames, syncs the
//! directory, then removes all but the newest `keep` files of the same kind
//! in that directory: a crash at any point leaves the previous files whole.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The file's bytes: `magic`, the header's length, `header`, `body`, CRC.
pub fn encode(magic: &[u8; 16], header: &[u8], body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(magic.len() + 8 + header.len() + body.len());
    out.extend_from_slice(magic);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(body);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The header and body of a file's bytes, once the magic and the CRC are
/// checked; the error says what is wrong (`what` names the kind of file,
/// "grainflow checkpoint").
pub fn decode<'a>(
    magic: &[u8; 16],
    bytes: &'a [u8],
    what: &str,
) -> Result<(&'a [u8], &'a [u8]), String> {
    if bytes.len() < magic.len() || &bytes[..magic.len()] != magic {
        return Err(format!("not a {what} (no magic bytes)"));
    }
    if bytes.len() < magic.len() + 8 {
        return Err(format!("truncated: {} bytes", bytes.len()));
    }
    let (data, tail) = bytes.split_at(bytes.len() - 4);
    let crc = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
    if crc32fast::hash(data) != crc {
        return Err(format!(
            "damaged or truncated: the CRC-32 of its {} bytes does not match",
            bytes.len()
        ));
    }
    let rest = &data[magic.len()..];
    let hlen = u32::from_le_bytes(rest[..4].try_into().expect("4 bytes")) as usize;
    let rest = &rest[4..];
    if hlen > rest.len() {
        return Err("header longer than the file".into());
    }
    Ok(rest.split_at(hlen))
}

/// A file's name for `step`: `<prefix><step, 12 digits><suffix>`.
pub fn file_name(prefix: &str, suffix: &str, step: u64) -> String {
    format!("{prefix}{step:012}{suffix}")
}

/// The step of a name made by [`file_name`] with this prefix and suffix.
pub fn step_of(name: &str, prefix: &str, suffix: &str) -> Option<u64> {
    name.strip_prefix(prefix)?
        .strip_suffix(suffix)?
        .parse()
        .ok()
}

/// The files of `dir` named by [`file_name`] with this prefix and suffix,
/// oldest first (by step).
pub fn list(dir: &Path, prefix: &str, suffix: &str) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if let Some(step) = e
            .file_name()
            .to_str()
            .and_then(|n| step_of(n, prefix, suffix))
        {
            v.push((step, e.path()));
        }
    }
    v.sort();
    Ok(v)
}

/// Why [`write_atomic`] failed: what was being done, on which path.
#[derive(Debug)]
pub struct WriteError {
    /// The path.
    pub path: PathBuf,
    /// What was being done.
    pub what: &'static str,
    /// The error.
    pub error: std::io::Error,
}

/// Writes `bytes` as `dir/<file_name(prefix, suffix, step)>` atomically
/// (`dir` created if needed), then keeps the newest `keep` such files;
/// returns the path. On an error the previous files are untouched and a
/// partial temporary file is removed.
pub fn write_atomic(
    dir: &Path,
    prefix: &str,
    suffix: &str,
    step: u64,
    bytes: &[u8],
    keep: usize,
) -> Result<PathBuf, WriteError> {
    fn fail(path: &Path, what: &'static str) -> impl FnOnce(std::io::Error) -> WriteError {
        let path = path.to_path_buf();
        move |error| WriteError { path, what, error }
    }
    std::fs::create_dir_all(dir).map_err(fail(dir, "creating the directory"))?;
    let name = file_name(prefix, suffix, step);
    let path = dir.join(&name);
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(fail(&tmp, "writing")(e));
    }
    std::fs::rename(&tmp, &path).map_err(fail(&path, "renaming into place"))?;
    // The rename itself durable.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    let all = list(dir, prefix, suffix).map_err(fail(dir, "listing"))?;
    for (_, old) in all.iter().take(all.len().saturating_sub(keep)) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAGIC: &[u8; 16] = b"grainflow-test\n\0";

    #[test]
    fn a_file_decodes_to_its_parts_and_every_damage_is_refused() {
        let bytes = encode(MAGIC, b"head", b"the body");
        assert_eq!(
            decode(MAGIC, &bytes, "test file").unwrap(),
            (&b"head"[..], &b"the body"[..])
        );
        for cut in 0..bytes.len() {
            assert!(
                decode(MAGIC, &bytes[..cut], "test file").is_err(),
                "cut {cut}"
            );
        }
        for k in 0..bytes.len() {
            let mut b = bytes.clone();
            b[k] ^= 0x01;
            assert!(decode(MAGIC, &b, "test file").is_err(), "byte {k}");
        }
        let e = decode(b"grainflow-othr\n\0", &bytes, "test file").unwrap_err();
        assert_eq!(e, "not a test file (no magic bytes)");
    }

    #[test]
    fn names_round_trip_and_others_are_not_ours() {
        let n = file_name("a-", ".x", 42);
        assert_eq!(n, "a-000000000042.x");
        assert_eq!(step_of(&n, "a-", ".x"), Some(42));
        assert_eq!(step_of(&n, "b-", ".x"), None);
        assert_eq!(step_of("a-12.y", "a-", ".x"), None);
    }
}
