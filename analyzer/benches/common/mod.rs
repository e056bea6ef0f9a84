//! What every benchmark of the analyzer shares: its result file, a dated
//! JSON object under `analyzer/benches/results/` (the figures the bench
//! printed, with the date, the machine's CPU and the options).

use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

/// The folder of the result files.
pub fn results_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("benches")
        .join("results")
}

/// Writes `figures` as `results/NAME-YYYY-MM-DDTHH-MM-SSZ[-quick].json`,
/// wrapped with the bench's name, the UTC time, the CPU model and whether
/// the run was quick; returns the file's path.
pub fn write_result(name: &str, quick: bool, figures: &str) -> anyhow::Result<PathBuf> {
    let figures: serde_json::Value = serde_json::from_str(figures)?;
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let stamp = utc_stamp(secs);
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_default();
    let doc = serde_json::json!({
        "bench": name,
        "utc": stamp,
        "quick": quick,
        "cpu": cpu,
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "figures": figures,
    });
    let dir = results_dir();
    std::fs::create_dir_all(&dir)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    let quick = if quick { "-quick" } else { "" };
    let file = dir.join(format!("{name}-{}{quick}.json", stamp.replace(':', "-")));
    std::fs::write(&file, serde_json::to_string_pretty(&doc)? + "\n")
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", file.display()))?;
    Ok(file)
}

/// `YYYY-MM-DDTHH:MM:SSZ` of `secs` seconds after the Unix epoch (the
/// proleptic Gregorian calendar; days to civil date after H. Hinnant).
pub fn utc_stamp(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_of_known_instants() {
        assert_eq!(utc_stamp(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_stamp(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_stamp(1_798_115_696), "2026-12-24T12:34:56Z");
    }
}
