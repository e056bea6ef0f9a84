//! Standard output for the commands' machine-readable results.

use anyhow::{Context, Result};
use std::io::Write;

/// Writes `text` to stdout and flushes it. A closed stdout (the reader went
/// away: `grainflow-analyze info FILE | head`) is not an error: the rest of
/// the output is unwanted, so it is dropped quietly (no panic, no message).
pub fn print_stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}
