//! Launch files: which scene, how to run the simulator and the analyzer,
//! whether to record, where the run directory goes.
//!
//! ```toml
//! version = 1
//! name = "quickstart"
//! scene = "scenes/quickstart.toml"     # relative to the launch file; or
//! # scene_inline = """ ...scene TOML... """
//! run_dir = "runs"                     # parent of runs/<name>-<timestamp>/
//!
//! [simulator]
//! threads = 0          # 0: all cores
//! frames_every = 100   # a frame every K steps
//! delivery = "lossless"
//! steps = 200000       # optional: overrides the scene's time.steps
//! checkpoint_every = 1000000  # simulator + analyzer checkpoints (0: none)
//!
//! [analyzer]
//! fluctuation = "ensemble"   # or "frame"
//! start = "auto"             # or "step:N", "frame:N"
//! bin_spacing = 0.5          # in mean diameters
//! target_mu = 0.05           # relative standard errors for `converged`
//! target_temperature = 0.05
//! target_residual = 0.1
//! report_every = 1.0         # seconds between dashboard refreshes
//! # The reference point of the live coefficient fits (optional): either
//! # reference = "table.json"   # a fit table, relative to the launch file
//! # or both of
//! # mu0 = 0.32
//! # phi0 = 0.611
//! residual_filter = "closed" # the fits' steadiness filter: or "paper"
//!
//! [record]
//! enabled = false
//! file = "run.mcap"          # inside the run directory
//! ```
//! Keys are snake_case like the scenes'; unknown keys are errors naming the
//! file and the key. `record.file` is a plain file name ending in `.mcap`
//! (no directory, not one of [`RUN_OUTPUTS`]): the recording cannot land
//! outside the run directory or over the run's other outputs.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Newest launch-file version this launcher reads.
pub const VERSION: u32 = 1;

/// The files the launcher, the simulator and the analyzer write into a run
/// directory besides the recording (whose name is `record.file`).
pub const RUN_OUTPUTS: &[&str] = &[
    "scene.toml",
    "launch.toml",
    "thermo.jsonl",
    "summary.json",
    "profiles.json",
    "terms.svg",
    "profiles.svg",
    "report.json",
    "simulator.log",
    "analyzer.log",
];

/// The recording's file name when `record.file` is not given.
pub const DEFAULT_RECORD_FILE: &str = "run.mcap";

/// Why `name` cannot be the recording's file name inside the run
/// directory, if it cannot.
fn bad_record_file(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        return Some("is empty");
    }
    if name.contains('/') || name.contains('\\') || Path::new(name).is_absolute() {
        return Some("must be a plain file name inside the run directory (no directory, not an absolute path)");
    }
    if name == "." || name == ".." {
        return Some("must be a file name, not . or ..");
    }
    if name.chars().any(char::is_control) {
        return Some("contains a control character");
    }
    if RUN_OUTPUTS.contains(&name) {
        return Some("is one of the run's own outputs, which the recording would overwrite");
    }
    match name.strip_suffix(".mcap") {
        Some(stem) if !stem.is_empty() => None,
        _ => Some("must end in .mcap (the recording is an MCAP file), e.g. \"run.mcap\""),
    }
}

/// A parsed launch file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// Format version.
    pub version: u32,
    /// Run name (the run directory is `<run_dir>/<name>-<timestamp>`).
    pub name: String,
    /// Scene file, relative to the launch file.
    pub scene: Option<PathBuf>,
    /// Scene TOML inline.
    pub scene_inline: Option<String>,
    /// Parent of the run directories.
    #[serde(default = "default_run_dir")]
    pub run_dir: PathBuf,
    /// Simulator options.
    #[serde(default)]
    pub simulator: SimulatorOptions,
    /// Analyzer options.
    #[serde(default)]
    pub analyzer: AnalyzerOptions,
    /// Recording.
    #[serde(default)]
    pub record: RecordOptions,
}

fn default_run_dir() -> PathBuf {
    PathBuf::from("runs")
}

/// `[simulator]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatorOptions {
    /// Worker threads (0: all cores).
    pub threads: usize,
    /// A frame every K steps.
    pub frames_every: u64,
    /// `lossless` or `lossy`.
    pub delivery: String,
    /// Steps (default: the scene's).
    pub steps: Option<u64>,
    /// A checkpoint of the simulator and the analyzer every N steps into
    /// the run directory's `checkpoints/` (0: none); `grainflow launch
    /// --resume DIR` goes on from the newest pair.
    pub checkpoint_every: u64,
}

/// The default checkpoint cadence of a launch, in steps.
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 1_000_000;

impl Default for SimulatorOptions {
    fn default() -> Self {
        SimulatorOptions {
            threads: 0,
            frames_every: 100,
            delivery: "lossless".into(),
            steps: None,
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
        }
    }
}

/// `[analyzer]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalyzerOptions {
    /// `ensemble` or `frame`.
    pub fluctuation: String,
    /// `auto`, `step:N` or `frame:N`.
    pub start: String,
    /// Bin spacing in mean diameters.
    pub bin_spacing: f64,
    /// Target relative standard error of the bulk μ.
    pub target_mu: f64,
    /// Target relative standard error of the bulk T.
    pub target_temperature: f64,
    /// Target relative standard error of the bulk residual.
    pub target_residual: f64,
    /// Seconds between dashboard refreshes.
    pub report_every: f64,
    /// A fit table (`table.json` of `grainflow-analyze fit`) whose `mu0`
    /// and `phi0` are the live fits' reference point; relative to the
    /// launch file. Not together with `mu0`/`phi0`.
    pub reference: Option<PathBuf>,
    /// The reference friction coefficient μ₀ (with `phi0`).
    pub mu0: Option<f64>,
    /// The reference packing fraction φ₀ (with `mu0`).
    pub phi0: Option<f64>,
    /// The residual of the live fits' steadiness filter: `closed` (with
    /// the spin flux, the default) or `paper`.
    pub residual_filter: grainflow_analyzer::fit::coefficients::ResidualFilter,
}

impl AnalyzerOptions {
    /// The `grainflow-analyze live` arguments of the reference point:
    /// `--reference FILE` (resolved against `base`, the launch file's
    /// directory; the file must exist) or `--mu0 X --phi0 Y`; none when no
    /// reference is given. `origin` names the launch file in errors.
    pub fn reference_args(&self, base: &Path, origin: &str) -> Result<Vec<String>, LaunchError> {
        if let Some(r) = &self.reference {
            let p = base.join(r);
            if !p.is_file() {
                return Err(LaunchError {
                    file: origin.to_string(),
                    msg: format!(
                        "analyzer.reference = {:?}: no such file {} (a table.json of `grainflow-analyze fit`, relative to the launch file)",
                        r.display().to_string(),
                        p.display()
                    ),
                });
            }
            return Ok(vec!["--reference".into(), p.display().to_string()]);
        }
        Ok(match (self.mu0, self.phi0) {
            (Some(m), Some(p)) => vec![
                "--mu0".into(),
                m.to_string(),
                "--phi0".into(),
                p.to_string(),
            ],
            _ => Vec::new(),
        })
    }
}

impl Default for AnalyzerOptions {
    /// The analyzer's own defaults.
    fn default() -> Self {
        let t = grainflow_analyzer::analysis::Targets::default();
        AnalyzerOptions {
            fluctuation: "ensemble".into(),
            start: "auto".into(),
            bin_spacing: grainflow_analyzer::cg::streamlines::DEFAULT_BIN_SPACING,
            target_mu: t.rel_err_mu,
            target_temperature: t.rel_err_t,
            target_residual: t.rel_err_residual,
            report_every: grainflow_analyzer::cli::DEFAULT_REPORT_EVERY,
            reference: None,
            residual_filter: Default::default(),
            mu0: None,
            phi0: None,
        }
    }
}

/// `[record]`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordOptions {
    /// Record to MCAP.
    pub enabled: bool,
    /// File name inside the run directory (checked by [`LaunchFile::parse`]).
    pub file: Option<String>,
}

impl RecordOptions {
    /// The recording's file name inside the run directory.
    pub fn file_name(&self) -> &str {
        self.file.as_deref().unwrap_or(DEFAULT_RECORD_FILE)
    }
}

/// A launch-file error, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {msg}")]
pub struct LaunchError {
    /// The launch file.
    pub file: String,
    /// What is wrong.
    pub msg: String,
}

impl LaunchFile {
    /// Parses launch-file text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, LaunchError> {
        let err = |msg: String| LaunchError {
            file: origin.to_string(),
            msg,
        };
        let f: LaunchFile =
            toml::from_str(text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        if f.version == 0 || f.version > VERSION {
            return Err(err(format!(
                "version = {}: this launcher reads launch files up to version {VERSION}",
                f.version
            )));
        }
        match (&f.scene, &f.scene_inline) {
            (Some(_), Some(_)) => {
                return Err(err("give either scene or scene_inline, not both".into()))
            }
            (None, None) => return Err(err("scene (a path) or scene_inline is required".into())),
            _ => {}
        }
        if f.name.is_empty()
            || !f
                .name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(err(format!(
                "name = {:?}: use letters, digits, - and _",
                f.name
            )));
        }
        if !matches!(f.simulator.delivery.as_str(), "lossless" | "lossy") {
            return Err(err(format!(
                "simulator.delivery = {:?}: use \"lossless\" or \"lossy\"",
                f.simulator.delivery
            )));
        }
        if f.simulator.frames_every == 0 {
            return Err(err("simulator.frames_every must be at least 1".into()));
        }
        if !matches!(f.analyzer.fluctuation.as_str(), "ensemble" | "frame") {
            return Err(err(format!(
                "analyzer.fluctuation = {:?}: use \"ensemble\" or \"frame\"",
                f.analyzer.fluctuation
            )));
        }
        if let Err(e) = f
            .analyzer
            .start
            .parse::<grainflow_analyzer::analysis::StartPolicy>()
        {
            return Err(err(format!("analyzer.start = {e}")));
        }
        for (k, v) in [
            ("analyzer.bin_spacing", f.analyzer.bin_spacing),
            ("analyzer.target_mu", f.analyzer.target_mu),
            ("analyzer.target_temperature", f.analyzer.target_temperature),
            ("analyzer.target_residual", f.analyzer.target_residual),
            ("analyzer.report_every", f.analyzer.report_every),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("{k} = {v}: must be positive")));
            }
        }
        check_reference(&f.analyzer).map_err(err)?;
        if let Some(name) = &f.record.file {
            if let Some(why) = bad_record_file(name) {
                return Err(err(format!("record.file = {name:?}: {why}")));
            }
        }
        Ok(f)
    }

    /// The text of a launch file (an error names the file).
    pub fn read(path: &Path) -> Result<String, LaunchError> {
        std::fs::read_to_string(path).map_err(|e| LaunchError {
            file: path.display().to_string(),
            msg: format!("cannot read: {e}"),
        })
    }
}

/// The reference keys of `[analyzer]`: `mu0` and `phi0` together or not
/// at all, not with `reference`; μ₀ > 0 and 0 < φ₀ < 1 (as the analyzer).
pub fn check_reference(a: &AnalyzerOptions) -> Result<(), String> {
    match (&a.reference, a.mu0, a.phi0) {
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
            return Err("analyzer.reference and analyzer.mu0/phi0: give the reference point one way, a fit table or both values".into())
        }
        (None, Some(_), None) => {
            return Err("analyzer.mu0 without analyzer.phi0: give both (or analyzer.reference = \"table.json\")".into())
        }
        (None, None, Some(_)) => {
            return Err("analyzer.phi0 without analyzer.mu0: give both (or analyzer.reference = \"table.json\")".into())
        }
        _ => {}
    }
    if let Some(m) = a.mu0 {
        if !(m.is_finite() && m > 0.0) {
            return Err(format!(
                "analyzer.mu0 = {m}: must be a positive friction coefficient"
            ));
        }
    }
    if let Some(p) = a.phi0 {
        if !(p.is_finite() && p > 0.0 && p < 1.0) {
            return Err(format!(
                "analyzer.phi0 = {p}: must be a packing fraction in (0, 1)"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_key_names_file_and_key() {
        let e = LaunchFile::parse(
            "version = 1\nname = \"a\"\nscene = \"s.toml\"\n[simulator]\nframes = 3\n",
            "x.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("x.toml:") && e.contains("frames"), "{e}");
    }

    #[test]
    fn bad_values_are_refused() {
        let base = "version = 1\nname = \"a\"\nscene = \"s.toml\"\n";
        for (extra, key) in [
            (
                "[simulator]\ndelivery = \"sometimes\"\n",
                "simulator.delivery",
            ),
            ("[analyzer]\nstart = \"later\"\n", "analyzer.start"),
            ("[analyzer]\nbin_spacing = -1.0\n", "analyzer.bin_spacing"),
            ("[simulator]\nframes_every = 0\n", "simulator.frames_every"),
        ] {
            let e = LaunchFile::parse(&format!("{base}{extra}"), "x.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{e}");
        }
        let e = LaunchFile::parse("version = 2\nname = \"a\"\nscene = \"s\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("version = 2"), "{e}");
        let e = LaunchFile::parse("version = 1\nname = \"a\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene"), "{e}");
    }

    /// Regression: `record.file = "profiles.json"` was accepted and the
    /// recording overwrote the analyzer's profiles; `../x` and absolute
    /// paths wrote outside the run directory.
    #[test]
    fn record_file_must_be_a_plain_mcap_name_that_is_not_an_output() {
        let base = "version = 1\nname = \"a\"\nscene = \"s.toml\"\n[record]\nenabled = true\n";
        for bad in [
            "profiles.json",
            "summary.json",
            "report.json",
            "thermo.jsonl",
            "scene.toml",
            "launch.toml",
            "analyzer.log",
            "terms.svg",
            "../x.mcap",
            "../x",
            "/tmp/x.mcap",
            "sub/run.mcap",
            "sub\\run.mcap",
            ".",
            "..",
            "",
            ".mcap",
            "run.txt",
            "run",
        ] {
            let text = format!("{base}file = {bad:?}\n");
            let e = LaunchFile::parse(&text, "x.toml")
                .err()
                .unwrap_or_else(|| panic!("record.file = {bad:?} accepted"))
                .to_string();
            assert!(e.starts_with("x.toml: record.file = "), "{bad:?}: {e}");
        }
        for good in ["run.mcap", "shear-2_b.mcap", "run.2.mcap"] {
            let l = LaunchFile::parse(&format!("{base}file = {good:?}\n"), "x.toml")
                .unwrap_or_else(|e| panic!("{good:?}: {e}"));
            assert_eq!(l.record.file_name(), good);
        }
        let l = LaunchFile::parse(base, "x.toml").unwrap();
        assert_eq!(l.record.file_name(), "run.mcap");
    }

    #[test]
    fn reference_keys_come_as_a_file_or_as_both_values() {
        let base = "version = 1\nname = \"a\"\nscene = \"s.toml\"\n[analyzer]\n";
        for (extra, want) in [
            ("mu0 = 0.3\n", "analyzer.mu0 without analyzer.phi0"),
            ("phi0 = 0.6\n", "analyzer.phi0 without analyzer.mu0"),
            (
                "reference = \"t.json\"\nmu0 = 0.3\nphi0 = 0.6\n",
                "give the reference point one way",
            ),
            ("mu0 = -0.3\nphi0 = 0.6\n", "analyzer.mu0 = -0.3"),
            (
                "mu0 = 0.0\nphi0 = 0.6\n",
                "analyzer.mu0 = 0: must be a positive",
            ),
            ("mu0 = 0.3\nphi0 = 1.6\n", "analyzer.phi0 = 1.6"),
        ] {
            let e = LaunchFile::parse(&format!("{base}{extra}"), "x.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with("x.toml: ") && e.contains(want),
                "{extra}: {e}"
            );
        }
        let l = LaunchFile::parse(&format!("{base}mu0 = 0.32\nphi0 = 0.611\n"), "x.toml").unwrap();
        assert_eq!(
            l.analyzer.reference_args(Path::new("."), "x.toml").unwrap(),
            ["--mu0", "0.32", "--phi0", "0.611"]
        );
        let l = LaunchFile::parse(
            &format!("{base}reference = \"no-such-table.json\"\n"),
            "x.toml",
        )
        .unwrap();
        let e = l
            .analyzer
            .reference_args(Path::new("/nonexistent-dir"), "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.toml: analyzer.reference = \"no-such-table.json\": no such file /nonexistent-dir/no-such-table.json"),
            "{e}"
        );
        let l = LaunchFile::parse(base, "x.toml").unwrap();
        assert!(l
            .analyzer
            .reference_args(Path::new("."), "x.toml")
            .unwrap()
            .is_empty());
    }
}
