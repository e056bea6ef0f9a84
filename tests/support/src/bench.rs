//! What every benchmark shares: its result file, a dated JSON object under
//! the crate's `benches/results/` holding the figures the bench printed, with
//! the UTC time, the machine's CPU, the options and the package version.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Writes `figures` as `DIR/NAME-YYYY-MM-DDTHH-MM-SSZ[-quick].json`, `DIR`
/// being `benches/results/` of the crate at `manifest_dir` (pass
/// `env!("CARGO_MANIFEST_DIR")`), wrapped with the bench's name, the UTC
/// time, the CPU model and count, and whether the run was quick; returns the
/// file's path. The error names the file or folder it could not write.
pub fn write_result(
    manifest_dir: &str,
    name: &str,
    quick: bool,
    figures: serde_json::Value,
) -> Result<PathBuf, String> {
    let utc = humantime::format_rfc3339_seconds(SystemTime::now()).to_string();
    let doc = serde_json::json!({
        "bench": name,
        "utc": utc,
        "quick": quick,
        "cpu": cpu_model(),
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "package_version": std::env::var("CARGO_PKG_VERSION").unwrap_or_default(),
        "figures": figures,
    });
    let dir = Path::new(manifest_dir).join("benches").join("results");
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let suffix = if quick { "-quick" } else { "" };
    let file = dir.join(format!("{name}-{}{suffix}.json", utc.replace(':', "-")));
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&file, text + "\n").map_err(|e| format!("writing {}: {e}", file.display()))?;
    Ok(file)
}

/// The CPU's model name from `/proc/cpuinfo` (empty where there is none).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    #[test]
    fn result_file_is_named_by_the_utc_second_and_holds_the_figures() {
        let dir =
            std::env::temp_dir().join(format!("grainflow-testkit-bench-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = super::write_result(
            dir.to_str().unwrap(),
            "probe",
            true,
            serde_json::json!({"x": 1.5}),
        )
        .unwrap();
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        // probe-YYYY-MM-DDTHH-MM-SSZ-quick.json
        assert!(
            name.starts_with("probe-20") && name.ends_with("Z-quick.json"),
            "{name}"
        );
        assert_eq!(
            name.len(),
            "probe-2026-12-24T16-00-00Z-quick.json".len(),
            "{name}"
        );
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(doc["figures"]["x"], 1.5);
        assert_eq!(doc["bench"], "probe");
        assert_eq!(doc["quick"], true);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// The command line of the simulator's benchmarks: `--quick` (or
/// `GRAINFLOW_BENCH_QUICK=1`), `--no-save`, `--cache-dir DIR`.
#[derive(Clone, Debug)]
pub struct SimBenchOptions {
    /// Small cells: a quick look, not the reported figures.
    pub quick: bool,
    /// The packing cache (default as for `grainflow-sim run`).
    pub cache: Option<PathBuf>,
    /// Write the result file.
    pub save: bool,
}

/// Parses the process's arguments as [`SimBenchOptions`].
pub fn sim_bench_options() -> Result<SimBenchOptions, String> {
    let mut o = SimBenchOptions {
        quick: std::env::var_os("GRAINFLOW_BENCH_QUICK").is_some_and(|v| v != "0" && !v.is_empty()),
        cache: None,
        save: true,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            // cargo bench passes --bench to every bench binary.
            "--bench" => {}
            "--quick" => o.quick = true,
            "--no-save" => o.save = false,
            "--cache-dir" => {
                o.cache = Some(PathBuf::from(
                    args.next().ok_or("--cache-dir needs a directory")?,
                ))
            }
            other => {
                return Err(format!(
                    "unknown argument {other:?} (known: --quick, --cache-dir DIR, --no-save)"
                ))
            }
        }
    }
    if o.cache.is_none() {
        o.cache = grainflow_sim::scene::default_cache_dir();
    }
    Ok(o)
}

/// Prints one line of a bench's tables on stdout; a closed stdout (`|
/// head`) ends the printing quietly (`open` turns false; the figures are
/// still measured and saved).
pub fn row(open: &mut bool, line: &str) {
    use std::io::Write;
    if *open {
        let mut out = std::io::stdout().lock();
        if writeln!(out, "{line}").and_then(|()| out.flush()).is_err() {
            *open = false;
        }
    }
}
