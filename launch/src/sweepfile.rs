//! Sweep files: a named set of launches (`[[run]]`), each a scene (or a
//! launch file) with dotted-key overrides, sharing defaults for the launch
//! sections. This module reads a sweep file and *materialises* every run:
//! the launch file and the scene text that `grainflow launch` will get,
//! checked before anything starts. Running them is `sweep.rs`'s job.
//!
//! ```toml
//! version = 1
//! name = "quick-3d"
//! run_dir = "runs"          # the sweep's directory is <run_dir>/<name>
//! [simulator]               # defaults for every run, keys as in launch files
//! threads = 1
//! [analyzer]
//! [record]
//! [[run]]
//! name = "simple-shear-I1e-2"
//! scene = "../scenes/simple-shear-3d.toml"   # or launch = "../presets/x.toml"
//! set = { "drive.bottom_velocity" = 1e-4, "cell.grains" = 1200 }
//! steps = 2000000                            # optional: simulator.steps
//! analyzer = { start = "step:1000000" }      # optional: this run's analyzer keys
//! ```
//!
//! Rules (each broken one is an error naming the sweep file, the line and
//! the key):
//! * keys are those above; `[simulator]`, `[analyzer]`, `[record]` take the
//!   launch-file keys. Paths are relative to the sweep file; an
//!   `analyzer.reference` in the sweep is relative to the sweep file, one in
//!   a run's launch file to that launch file (both are made absolute in the
//!   materialised launch file).
//! * a run's launch sections: the sweep's defaults, then the keys its
//!   launch file writes (a launch file is the more specific), then `steps`
//!   and the run's own `analyzer` keys (a `reference` there is relative to
//!   the sweep file).
//!   A layer that gives any of `reference`/`mu0`/`phi0` replaces all three.
//! * `set` replaces values the scene has; it adds no keys (a misspelt key is
//!   an error, not a silently ignored one). Keys are dotted paths
//!   (`"drive.pressure"`, or nested tables); the new value must be of the
//!   old one's kind (a number for a number: integers and floats mix, as the
//!   scenes write `gravity = 0`; a string for a string; an array for an
//!   array). The scene with its overrides must then pass the simulator's
//!   checks.
//! * run names are letters, digits, `-` and `_`, unique, and not `inputs`
//!   (the directory of the materialised files).

use crate::launchfile::{self, LaunchFile};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Newest sweep-file version this launcher reads.
pub const VERSION: u32 = 1;

/// The sweep directory's entry holding the materialised launch and scene
/// files of each run (`inputs/<run>/launch.toml`, `inputs/<run>/scene.toml`).
pub const INPUTS_DIR: &str = "inputs";

/// A sweep-file error: the file, the line when known, what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}", self.render())]
pub struct SweepError {
    /// The sweep file.
    pub file: String,
    /// 1-based line of the offending key, when known.
    pub line: Option<usize>,
    /// What is wrong.
    pub msg: String,
}

impl SweepError {
    fn render(&self) -> String {
        match self.line {
            Some(l) => format!("{}:{l}: {}", self.file, self.msg),
            None => format!("{}: {}", self.file, self.msg),
        }
    }
}

/// Several errors of one sweep file (every run is checked before any
/// starts), one per line.
#[derive(Debug, thiserror::Error)]
#[error("{}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n"))]
pub struct SweepErrors(pub Vec<SweepError>);

/// A sweep file as written (typed: unknown keys are refused by serde with
/// their line).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepToml {
    version: u32,
    name: String,
    run_dir: Option<PathBuf>,
    /// Parsed for its checks (unknown keys with their lines); the raw
    /// table is what the runs get.
    #[serde(default, rename = "simulator")]
    _simulator: Option<launchfile::SimulatorOptions>,
    #[serde(default)]
    analyzer: Option<launchfile::AnalyzerOptions>,
    #[serde(default, rename = "record")]
    _record: Option<launchfile::RecordOptions>,
    #[serde(default)]
    run: Vec<RunToml>,
    #[serde(default)]
    fit: FitToml,
}

/// `[fit]`: how the fit across the runs takes its reference point and
/// which residual its steadiness filter reads.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FitToml {
    #[serde(default)]
    reference: FitReference,
    #[serde(default)]
    residual_filter: grainflow_analyzer::fit::coefficients::ResidualFilter,
}

/// `[fit] reference`: `"lowest-i"` (the lowest-I homogeneous run, the
/// paper's) or `"extrapolate"` (lines μ(I), φ(I) through the homogeneous
/// runs at I → 0: `grainflow analyze fit --extrapolate-reference`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FitReference {
    /// The lowest-I homogeneous run.
    #[default]
    LowestI,
    /// Extrapolated to I → 0.
    Extrapolate,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunToml {
    name: String,
    scene: Option<PathBuf>,
    launch: Option<PathBuf>,
    set: Option<toml::Table>,
    steps: Option<u64>,
    /// Analyzer keys of this run alone (over the sweep's defaults and its
    /// launch file's).
    analyzer: Option<toml::Table>,
}

/// One materialised run of a sweep.
#[derive(Clone, Debug)]
pub struct Run {
    /// The run's name (its directory `DIR/<name>/`).
    pub name: String,
    /// Line of its `[[run]]` in the sweep file.
    pub line: usize,
    /// Where its scene came from (for the reports).
    pub scene_origin: String,
    /// The materialised launch file (its scene is `scene.toml` beside it).
    pub launch_toml: String,
    /// The materialised scene (the scene with the `set` overrides).
    pub scene_toml: String,
    /// Simulator threads per run (`0`: all cores).
    pub threads: usize,
    /// Steps the run will take (the launch file's or the scene's).
    pub steps: u64,
    /// The run's settings, as data: `{"launch": ..., "scene": ...}` (no
    /// comments, no formatting), what the completion marker's hash covers.
    pub settings: serde_json::Value,
    /// SHA-1 of the canonical JSON text of `settings`.
    pub settings_sha1: String,
}

/// A sweep file with every run materialised and checked.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The sweep file.
    pub path: PathBuf,
    /// `name`.
    pub name: String,
    /// `run_dir` (default `runs`, relative to the current directory as in
    /// launch files): the default sweep directory is `<run_dir>/<name>`.
    pub run_dir: PathBuf,
    /// The runs, in file order.
    pub runs: Vec<Run>,
    /// `[fit] reference`.
    pub fit_reference: FitReference,
    /// `[fit] residual_filter`: the steadiness filter of the fit across
    /// the runs (`closed`, the default, or `paper`).
    pub fit_residual_filter: grainflow_analyzer::fit::coefficients::ResidualFilter,
}

/// Byte offset → 1-based line.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The `[[run]]` tables of the parsed document (array of tables or an
/// inline array of inline tables).
fn run_tables(doc: &toml_edit::Table) -> Vec<&dyn toml_edit::TableLike> {
    match doc.get("run") {
        Some(toml_edit::Item::ArrayOfTables(a)) => {
            a.iter().map(|t| t as &dyn toml_edit::TableLike).collect()
        }
        Some(toml_edit::Item::Value(toml_edit::Value::Array(a))) => a
            .iter()
            .filter_map(|v| v.as_inline_table().map(|t| t as &dyn toml_edit::TableLike))
            .collect(),
        _ => Vec::new(),
    }
}

/// A leaf of a `set` table: its dotted path, its value, its line.
struct SetLeaf {
    path: Vec<String>,
    value: toml_edit::Value,
    line: Option<usize>,
}

/// Flattens a `set` table (quoted dotted keys, nested tables) into leaves.
fn flatten_set(
    text: &str,
    t: &dyn toml_edit::TableLike,
    prefix: &[String],
    out: &mut Vec<SetLeaf>,
) {
    for (k, _) in t.iter() {
        let Some((key, item)) = t.get_key_value(k) else {
            continue;
        };
        let line = key
            .span()
            .or_else(|| item.span())
            .map(|s| line_of(text, s.start));
        let mut path = prefix.to_vec();
        path.extend(k.split('.').map(str::to_string));
        match item {
            toml_edit::Item::Table(sub) => flatten_set(text, sub, &path, out),
            toml_edit::Item::Value(toml_edit::Value::InlineTable(sub)) => {
                flatten_set(text, sub, &path, out)
            }
            toml_edit::Item::Value(v) => out.push(SetLeaf {
                path,
                value: v.clone(),
                line,
            }),
            _ => {}
        }
    }
}

/// What kind of value a TOML value is, for the `set` type check (integers
/// and floats are both numbers).
fn kind(v: &toml_edit::Value) -> &'static str {
    match v {
        toml_edit::Value::String(_) => "a string",
        toml_edit::Value::Integer(_) | toml_edit::Value::Float(_) => "a number",
        toml_edit::Value::Boolean(_) => "a boolean",
        toml_edit::Value::Datetime(_) => "a date-time",
        toml_edit::Value::Array(_) => "an array",
        toml_edit::Value::InlineTable(_) => "a table",
    }
}

/// Applies `set` to a scene's text: replaces each leaf's value, keeping the
/// scene's comments and layout. An error is `(line, message)`.
pub fn apply_set(
    scene_text: &str,
    scene_name: &str,
    set: &[(String, toml_edit::Value, Option<usize>)],
) -> Result<String, (Option<usize>, String)> {
    let mut doc: toml_edit::DocumentMut = scene_text
        .parse()
        .map_err(|e| (None, format!("{scene_name}: {e}")))?;
    for (dotted, value, line) in set {
        let path: Vec<&str> = dotted.split('.').collect();
        let err = |m: String| (*line, format!("set {dotted:?}: {m}"));
        let mut item: &mut toml_edit::Item = doc.as_item_mut();
        for (i, seg) in path.iter().enumerate() {
            let Some(t) = item.as_table_like_mut() else {
                return Err(err(format!(
                    "{scene_name}: {} is not a table",
                    path[..i].join(".")
                )));
            };
            match t.get_mut(seg) {
                Some(next) => item = next,
                None => {
                    return Err(err(format!(
                        "{scene_name} has no key {dotted} (set replaces keys the scene has and adds none; write optional keys into the scene)"
                    )))
                }
            }
        }
        let Some(old) = item.as_value_mut() else {
            return Err(err(format!(
                "{dotted} is a table in {scene_name}; set its keys one by one (\"{dotted}.key\")"
            )));
        };
        if kind(old) != kind(value) {
            return Err(err(format!(
                "{dotted} is {} in {scene_name}, the sweep gives {}",
                kind(old),
                kind(value)
            )));
        }
        let decor = old.decor().clone();
        let mut new = value.clone();
        *new.decor_mut() = decor;
        *old = new;
    }
    Ok(doc.to_string())
}

/// The raw launch sections of a TOML text (`simulator`, `analyzer`,
/// `record` as tables; missing ones empty).
fn sections(v: &toml::Table) -> [toml::Table; 3] {
    ["simulator", "analyzer", "record"].map(|k| {
        v.get(k)
            .and_then(|t| t.as_table())
            .cloned()
            .unwrap_or_default()
    })
}

/// Makes `analyzer.reference` absolute against `base`.
fn absolute_reference(analyzer: &mut toml::Table, base: &Path) {
    if let Some(toml::Value::String(r)) = analyzer.get("reference") {
        let p = base.join(r);
        let p = std::path::absolute(&p).unwrap_or(p);
        analyzer.insert(
            "reference".into(),
            toml::Value::String(p.display().to_string()),
        );
    }
}

/// Overlays `top` on `base` (key by key); in `[analyzer]`, a layer giving
/// any reference key replaces all three.
fn overlay(base: &mut toml::Table, top: &toml::Table, analyzer: bool) {
    const REF: [&str; 3] = ["reference", "mu0", "phi0"];
    if analyzer && REF.iter().any(|k| top.contains_key(*k)) {
        for k in REF {
            base.remove(k);
        }
    }
    for (k, v) in top {
        base.insert(k.clone(), v.clone());
    }
}

fn valid_name(n: &str) -> bool {
    !n.is_empty()
        && n.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// SHA-1 (hex) of the canonical JSON of `v`.
pub fn settings_hash(v: &serde_json::Value) -> String {
    sha1_smol::Sha1::from(v.to_string()).digest().to_string()
}

/// The TOML value as JSON data (for the settings record).
fn to_json(v: &toml::Value) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

impl Sweep {
    /// Reads, checks and materialises a sweep file. `validate_scene(text,
    /// origin)` runs the simulator's checks on a materialised scene. Every
    /// run is checked; all errors are returned together.
    pub fn load(
        path: &Path,
        validate_scene: &dyn Fn(&str, &str) -> anyhow::Result<()>,
    ) -> Result<Sweep, SweepErrors> {
        let file = path.display().to_string();
        let one = |line: Option<usize>, msg: String| {
            SweepErrors(vec![SweepError {
                file: file.clone(),
                line,
                msg,
            }])
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| one(None, format!("cannot read: {e}")))?;
        let typed: SweepToml = toml::from_str(&text).map_err(|e| {
            let line = e.span().map(|s| line_of(&text, s.start));
            one(line, e.message().trim_end().to_string())
        })?;
        let raw: toml::Table = toml::from_str(&text).map_err(|e| one(None, e.to_string()))?;
        let doc =
            toml_edit::ImDocument::parse(text.as_str()).map_err(|e| one(None, e.to_string()))?;
        let key_line = |t: &dyn toml_edit::TableLike, k: &str| {
            t.get_key_value(k)
                .and_then(|(key, item)| key.span().or_else(|| item.span()))
                .map(|s| line_of(&text, s.start))
        };
        if typed.version == 0 || typed.version > VERSION {
            return Err(one(
                key_line(doc.as_table(), "version"),
                format!(
                    "version = {}: this launcher reads sweep files up to version {VERSION}",
                    typed.version
                ),
            ));
        }
        if !valid_name(&typed.name) {
            return Err(one(
                key_line(doc.as_table(), "name"),
                format!("name = {:?}: use letters, digits, - and _", typed.name),
            ));
        }
        if typed.run.is_empty() {
            return Err(one(
                None,
                "no [[run]]: a sweep needs at least one run".into(),
            ));
        }
        if let Some(a) = &typed.analyzer {
            if let Err(m) = launchfile::check_reference(a) {
                return Err(one(key_line(doc.as_table(), "analyzer"), m));
            }
        }
        let base = path.parent().unwrap_or(Path::new("")).to_path_buf();
        let [d_sim, mut d_an, d_rec] = sections(&raw);
        absolute_reference(&mut d_an, &base);
        if let Some(r) = d_an.get("reference").and_then(|r| r.as_str()) {
            if !Path::new(r).is_file() {
                return Err(one(
                    key_line(doc.as_table(), "analyzer"),
                    format!("analyzer.reference: no such file {r} (relative to the sweep file)"),
                ));
            }
        }
        let tables = run_tables(doc.as_table());
        let mut errors = Vec::new();
        let mut runs = Vec::new();
        let mut seen: BTreeMap<String, usize> = BTreeMap::new();
        for (i, r) in typed.run.iter().enumerate() {
            let t = tables.get(i).copied();
            let run_line = t
                .and_then(|t| {
                    t.get_key_value("name")
                        .and_then(|(k, item)| k.span().or_else(|| item.span()))
                })
                .map(|s| line_of(&text, s.start));
            let kl = |k: &str| t.and_then(|t| key_line(t, k)).or(run_line);
            let mut err = |line: Option<usize>, msg: String| {
                errors.push(SweepError {
                    file: file.clone(),
                    line,
                    msg: format!("run {:?}: {msg}", r.name),
                })
            };
            if !valid_name(&r.name) || r.name == INPUTS_DIR {
                err(
                    kl("name"),
                    format!(
                        "name = {:?}: use letters, digits, - and _ (not \"{INPUTS_DIR}\", the directory of the materialised files); it names the run's directory",
                        r.name
                    ),
                );
                continue;
            }
            if let Some(prev) = seen.insert(r.name.clone(), run_line.unwrap_or(0)) {
                err(
                    kl("name"),
                    format!("duplicate run name (also at line {prev}); each run needs a directory of its own"),
                );
                continue;
            }
            let (sec, scene_path, scene_key) = match (&r.scene, &r.launch) {
                (Some(_), Some(_)) => {
                    err(run_line, "give either scene or launch, not both".into());
                    continue;
                }
                (None, None) => {
                    err(
                        run_line,
                        "scene (a scene file) or launch (a launch file) is required".into(),
                    );
                    continue;
                }
                (Some(s), None) => (None, base.join(s), "scene"),
                (None, Some(l)) => {
                    let lp = base.join(l);
                    let ltext = match std::fs::read_to_string(&lp) {
                        Ok(t) => t,
                        Err(e) => {
                            err(
                                kl("launch"),
                                format!(
                                    "launch = {:?}: cannot read {}: {e}",
                                    l.display().to_string(),
                                    lp.display()
                                ),
                            );
                            continue;
                        }
                    };
                    let origin = lp.display().to_string();
                    let lf = match LaunchFile::parse(&ltext, &origin) {
                        Ok(lf) => lf,
                        Err(e) => {
                            err(
                                kl("launch"),
                                format!("launch = {:?}: {e}", l.display().to_string()),
                            );
                            continue;
                        }
                    };
                    let Some(s) = &lf.scene else {
                        err(kl("launch"), format!("launch = {:?}: a sweep run's launch file needs a scene file (scene_inline is not supported here)", l.display().to_string()));
                        continue;
                    };
                    let lraw: toml::Table = toml::from_str(&ltext).unwrap_or_default();
                    let mut sec = sections(&lraw);
                    absolute_reference(&mut sec[1], lp.parent().unwrap_or(Path::new("")));
                    let sp = lp.parent().unwrap_or(Path::new("")).join(s);
                    (Some(sec), sp, "launch")
                }
            };
            let scene_text = match std::fs::read_to_string(&scene_path) {
                Ok(t) => t,
                Err(e) => {
                    err(
                        kl(scene_key),
                        format!(
                            "{scene_key}: cannot read the scene {}: {e}",
                            scene_path.display()
                        ),
                    );
                    continue;
                }
            };
            let scene_origin = scene_path.display().to_string();
            // `set`, flattened with the lines of its keys.
            let mut leaves = Vec::new();
            if let Some(set) = t.and_then(|t| t.get("set")).and_then(|s| s.as_table_like()) {
                flatten_set(&text, set, &[], &mut leaves);
            }
            let set: Vec<(String, toml_edit::Value, Option<usize>)> = leaves
                .into_iter()
                .map(|l| (l.path.join("."), l.value, l.line.or(kl("set"))))
                .collect();
            let _ = &r.set; // checked by serde to be a table
            let mut scene_toml = match apply_set(&scene_text, &scene_origin, &set) {
                Ok(s) => s,
                Err((line, m)) => {
                    err(line, m);
                    continue;
                }
            };
            let set_text = set
                .iter()
                .map(|(k, v, _)| format!("{k} = {}", v.to_string().trim()))
                .collect::<Vec<_>>()
                .join(", ");
            scene_toml = format!(
                "# Materialised by `grainflow sweep` from {file}, run {:?}: the scene {scene_origin}{}.\n{scene_toml}",
                r.name,
                if set.is_empty() { String::new() } else { format!(" with {set_text}") }
            );
            let origin = format!(
                "{file}: run {:?} (the scene {scene_origin} with its set overrides)",
                r.name
            );
            if let Err(e) = validate_scene(&scene_toml, &origin) {
                err(
                    kl("set").or(run_line),
                    format!("the scene fails the simulator's checks: {e:#}"),
                );
                continue;
            }
            // The launch sections: sweep defaults, the launch file's keys, `steps`.
            let mut s_sim = d_sim.clone();
            let mut s_an = d_an.clone();
            let mut s_rec = d_rec.clone();
            if let Some([l_sim, l_an, l_rec]) = &sec {
                overlay(&mut s_sim, l_sim, false);
                overlay(&mut s_an, l_an, true);
                overlay(&mut s_rec, l_rec, false);
            }
            if let Some(a) = &r.analyzer {
                let mut a = a.clone();
                absolute_reference(&mut a, &base);
                overlay(&mut s_an, &a, true);
            }
            if let Some(n) = r.steps {
                s_sim.insert(
                    "steps".into(),
                    toml::Value::Integer(n.min(i64::MAX as u64) as i64),
                );
            }
            let mut lt = toml::Table::new();
            lt.insert("version".into(), toml::Value::Integer(1));
            lt.insert("name".into(), toml::Value::String(r.name.clone()));
            lt.insert("scene".into(), toml::Value::String("scene.toml".into()));
            lt.insert("simulator".into(), toml::Value::Table(s_sim));
            lt.insert("analyzer".into(), toml::Value::Table(s_an));
            lt.insert("record".into(), toml::Value::Table(s_rec));
            let launch_body = toml::to_string(&lt).unwrap_or_default();
            let launch_toml = format!(
                "# Materialised by `grainflow sweep` from {file}, run {:?} (scene: scene.toml beside this file).\n{launch_body}",
                r.name
            );
            let lorigin = format!("{file}: run {:?} (its launch settings)", r.name);
            let lf = match LaunchFile::parse(&launch_toml, &lorigin) {
                Ok(lf) => lf,
                Err(e) => {
                    // A run's own analyzer keys are the likeliest culprit.
                    let line = if r.analyzer.is_some() {
                        kl("analyzer").or(kl(scene_key))
                    } else {
                        kl(scene_key)
                    };
                    err(line, e.msg);
                    continue;
                }
            };
            if let Err(e) = lf.analyzer.reference_args(Path::new(""), &lorigin) {
                err(kl(scene_key), e.msg);
                continue;
            }
            let scene_value: toml::Value = match toml::from_str(&scene_toml) {
                Ok(v) => v,
                Err(e) => {
                    err(run_line, format!("the materialised scene: {e}"));
                    continue;
                }
            };
            let scene_steps = scene_value
                .get("time")
                .and_then(|t| t.get("steps"))
                .and_then(|s| s.as_integer())
                .unwrap_or(0) as u64;
            let settings = serde_json::json!({
                "launch": to_json(&toml::Value::Table(lt)),
                "scene": to_json(&scene_value),
            });
            runs.push(Run {
                name: r.name.clone(),
                line: run_line.unwrap_or(0),
                scene_origin,
                launch_toml,
                scene_toml,
                threads: lf.simulator.threads,
                steps: lf.simulator.steps.unwrap_or(scene_steps),
                settings_sha1: settings_hash(&settings),
                settings,
            });
        }
        if !errors.is_empty() {
            return Err(SweepErrors(errors));
        }
        Ok(Sweep {
            path: path.to_path_buf(),
            name: typed.name,
            run_dir: typed.run_dir.unwrap_or_else(|| PathBuf::from("runs")),
            fit_reference: typed.fit.reference,
            fit_residual_filter: typed.fit.residual_filter,
            runs,
        })
    }
}

/// The dotted keys whose values differ between two settings records (for
/// the message refusing a changed completed run).
pub fn changed_keys(a: &serde_json::Value, b: &serde_json::Value) -> Vec<String> {
    fn flat(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flat(&p, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let (mut fa, mut fb) = (BTreeMap::new(), BTreeMap::new());
    flat("", a, &mut fa);
    flat("", b, &mut fb);
    let mut keys: Vec<String> = fa
        .keys()
        .chain(fb.keys())
        .filter(|k| fa.get(*k) != fb.get(*k))
        .cloned()
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCENE: &str = "# a scene\nversion = 1\n[time]\ndt = 0.2 # the step\nsteps = 100\n[drive]\ngravity = 0\nname = \"x\"\n";

    fn set(pairs: &[(&str, &str)]) -> Vec<(String, toml_edit::Value, Option<usize>)> {
        pairs
            .iter()
            .map(|(k, v)| {
                (
                    k.to_string(),
                    v.parse::<toml_edit::Value>().unwrap(),
                    Some(7),
                )
            })
            .collect()
    }

    #[test]
    fn set_replaces_values_keeping_comments() {
        let out = apply_set(
            SCENE,
            "s.toml",
            &set(&[("time.dt", "0.1"), ("drive.gravity", "2.5e-7")]),
        )
        .unwrap();
        let v: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(v["time"]["dt"].as_float(), Some(0.1));
        assert_eq!(v["drive"]["gravity"].as_float(), Some(2.5e-7));
        assert_eq!(v["time"]["steps"].as_integer(), Some(100));
        assert!(
            out.contains("# a scene") && out.contains("# the step"),
            "{out}"
        );
    }

    #[test]
    fn set_refuses_missing_keys_and_other_kinds() {
        for (k, v, want) in [
            ("time.dtt", "0.1", "s.toml has no key time.dtt"),
            ("cell.grains", "10", "s.toml has no key cell.grains"),
            ("time", "1", "time is a table in s.toml"),
            (
                "drive.name",
                "3",
                "drive.name is a string in s.toml, the sweep gives a number",
            ),
            (
                "time.steps",
                "\"many\"",
                "time.steps is a number in s.toml, the sweep gives a string",
            ),
            ("time.dt.x", "1", "time.dt is not a table"),
        ] {
            let (line, m) = apply_set(SCENE, "s.toml", &set(&[(k, v)])).unwrap_err();
            assert_eq!(line, Some(7));
            assert!(
                m.starts_with(&format!("set {k:?}: ")) && m.contains(want),
                "{k}: {m}"
            );
        }
    }

    #[test]
    fn changed_keys_name_the_differences() {
        let a = serde_json::json!({"scene": {"time": {"steps": 1, "dt": 0.2}}, "launch": {"name": "a"}});
        let b = serde_json::json!({"scene": {"time": {"steps": 2, "dt": 0.2}}, "launch": {"name": "a"}});
        assert_eq!(changed_keys(&a, &b), ["scene.time.steps"]);
        assert!(changed_keys(&a, &a).is_empty());
        assert_ne!(settings_hash(&a), settings_hash(&b));
        assert_eq!(settings_hash(&a).len(), 40);
    }
}
