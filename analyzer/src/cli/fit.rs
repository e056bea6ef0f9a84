//! `grainflow-analyze fit PROFILES.json... [--out DIR]`: the fits across
//! runs (analyzer/README.md, Fits across runs), and the fit options
//! shared with `live` and `replay` (`--reference TABLE.json`,
//! `--mu0 X --phi0 Y`, `--residual-filter`). Reads the files, hands plain data to
//! [`crate::fit::table::aggregate`], writes table.json, table.md and
//! points.csv atomically and prints a summary. Errors name the file and
//! the key.

use crate::fit::coefficients::{FitSettings, GivenReference, ResidualFilter};
use crate::fit::points::{boolean, parse_points, type_name, KeyError};
use crate::fit::table::{
    aggregate, aggregate_all, extrapolated_reference, unique_names, RunPoints, Table,
};
use crate::report::scalings::{scalings_png, scalings_svg, ScalingFit, ScalingPoint};
use crate::report::write_atomic;
use anyhow::{bail, Context, Result};
use serde_json::Value as Json;
use std::path::{Path, PathBuf};

/// The fits' options shared by `live`, `replay` and `fit`: the given
/// reference point and the residual of the steadiness filter.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct FitOptions {
    /// Reference point (μ₀, φ₀) of the coefficient fits: the `mu0` and
    /// `phi0` of a table.json written by `grainflow-analyze fit` (default:
    /// the lowest-I homogeneous point among the fitted ones).
    #[arg(long, value_name = "TABLE.json", conflicts_with_all = ["mu0", "phi0"])]
    pub reference: Option<PathBuf>,
    /// Reference μ₀ of the coefficient fits (with --phi0).
    #[arg(long, requires = "phi0", allow_negative_numbers = true)]
    pub mu0: Option<f64>,
    /// Reference φ₀ of the coefficient fits (with --mu0).
    #[arg(long, requires = "mu0", allow_negative_numbers = true)]
    pub phi0: Option<f64>,
    /// The residual of the points' steadiness filter |R|/χ < 0.1: the
    /// budget closed with the spin part of the contact energy flux, or the
    /// paper's R = P + D − χ.
    #[arg(long, value_enum, default_value_t = ResidualFilter::Closed)]
    pub residual_filter: ResidualFilter,
}

/// Checks a reference's values; `what` names where they came from.
fn check_reference(mu0: f64, phi0: f64, mu_name: &str, phi_name: &str) -> Result<()> {
    if !(mu0.is_finite() && mu0 > 0.0) {
        bail!("{mu_name} {mu0}: must be positive");
    }
    if !(phi0.is_finite() && phi0 > 0.0 && phi0 < 1.0) {
        bail!("{phi_name} {phi0}: must lie in (0, 1)");
    }
    Ok(())
}

/// The `mu0`, `phi0` of a table.json as a given reference.
///
/// # Errors
/// The file cannot be read, is not JSON, or its `mu0` or `phi0` is
/// missing, null (that fit had no reference) or out of range; the error
/// names the file and the key.
pub fn read_reference(path: &Path) -> Result<GivenReference> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Json = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a JSON document", path.display()))?;
    let get = |key: &str| -> Result<f64> {
        match v.get(key) {
            None => bail!("{}: key {key}: missing (not a table.json?)", path.display()),
            Some(Json::Null) => bail!(
                "{}: key {key}: null (that fit found no reference point)",
                path.display()
            ),
            Some(Json::Number(n)) => n
                .as_f64()
                .with_context(|| format!("{}: key {key}: not a number", path.display())),
            Some(other) => bail!(
                "{}: key {key}: expected a number, found {}",
                path.display(),
                type_name(other)
            ),
        }
    };
    let (mu0, phi0) = (get("mu0")?, get("phi0")?);
    check_reference(
        mu0,
        phi0,
        &format!("{}: key mu0", path.display()),
        &format!("{}: key phi0", path.display()),
    )?;
    Ok(GivenReference {
        mu0,
        phi0,
        source: format!("given (--reference {})", path.display()),
    })
}

impl FitOptions {
    /// The given reference, if any; errors name the option or the file
    /// and key.
    pub fn reference(&self) -> Result<Option<GivenReference>> {
        if let Some(p) = &self.reference {
            return read_reference(p).map(Some);
        }
        match (self.mu0, self.phi0) {
            (Some(mu0), Some(phi0)) => {
                check_reference(mu0, phi0, "--mu0", "--phi0")?;
                Ok(Some(GivenReference {
                    mu0,
                    phi0,
                    source: "given (--mu0/--phi0)".to_string(),
                }))
            }
            (None, None) => Ok(None),
            // clap's `requires` makes these unreachable from the command line.
            _ => bail!("--mu0 and --phi0 go together"),
        }
    }

    /// [`FitSettings::default`] with the given reference and filter.
    pub fn fit_settings(&self) -> Result<FitSettings> {
        Ok(FitSettings {
            reference: self.reference()?,
            residual: self.residual_filter,
            ..FitSettings::default()
        })
    }
}

/// `fit PROFILES.json... [--out DIR] [reference options]`.
#[derive(clap::Args, Debug)]
pub struct FitArgs {
    /// The runs' profiles.json files (a run's name is its file's directory).
    #[arg(required = true, value_name = "PROFILES.json")]
    pub files: Vec<PathBuf>,
    /// Directory for table.json, table.md and points.csv (created if
    /// needed; those three files are replaced, each atomically).
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out: PathBuf,
    /// The reference point (default: the lowest-I homogeneous run) and
    /// the residual filter.
    #[command(flatten)]
    pub reference: FitOptions,
    /// Take μ₀, φ₀ from lines μ(I), φ(I) through the steady homogeneous
    /// runs, extrapolated to I → 0 (for sweeps that cannot afford the
    /// paper's I = O(1e-4); table.json's `reference` says so).
    #[arg(long, conflicts_with_all = ["reference", "mu0", "phi0"])]
    pub extrapolate_reference: bool,
    /// Pool the points of every run, also those not steady by the
    /// criteria (table.json's `unsteady_pooled` names them; table.md's row
    /// says "with unsteady runs").
    #[arg(long)]
    pub include_unsteady: bool,
}

fn key_error(path: &Path, e: KeyError) -> anyhow::Error {
    anyhow::anyhow!("{}: {e}", path.display())
}

/// The directory name of a profiles.json (its run's name).
fn run_name(path: &Path) -> String {
    let from = |p: &Path| {
        p.parent()
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
    };
    from(path)
        .or_else(|| path.canonicalize().ok().as_deref().and_then(from))
        .unwrap_or_else(|| path.display().to_string())
}

/// The object at `key` of `v` (`prefix` names `v` in the message), or an
/// error naming the file and the key.
fn object<'a>(path: &Path, v: &'a Json, prefix: &str, key: &str) -> Result<&'a Json> {
    match v.get(key) {
        Some(s @ Json::Object(_)) => Ok(s),
        Some(other) => bail!(
            "{}: key {prefix}{key}: expected an object, found {}",
            path.display(),
            type_name(other)
        ),
        None => bail!("{}: key {prefix}{key}: missing", path.display()),
    }
}

/// Reads one run's profiles.json (`name` unset: see [`read_runs`]).
///
/// # Errors
/// Naming the file and, for a missing key or a value of the wrong type,
/// the key.
pub fn read_run(path: &Path) -> Result<RunPoints> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Json = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a JSON document", path.display()))?;
    let summary = object(path, &v, "", "summary")?;
    let dim = match summary.get("dim") {
        Some(d) => match d.as_u64() {
            Some(d @ (2 | 3)) => d as u32,
            _ => bail!("{}: key summary.dim: {d} is not 2 or 3", path.display()),
        },
        None => bail!("{}: key summary.dim: missing", path.display()),
    };
    let family = match summary.get("family") {
        Some(Json::String(s)) => s.clone(),
        Some(Json::Null) => "other".to_string(),
        Some(other) => bail!(
            "{}: key summary.family: expected a string, found {}",
            path.display(),
            type_name(other)
        ),
        None => bail!("{}: key summary.family: missing", path.display()),
    };
    let verdict = object(path, summary, "summary.", "steady_state")?;
    let steady =
        boolean(verdict, "summary.steady_state.", "holds").map_err(|e| key_error(path, e))?;
    let why_not = verdict
        .get("why_not")
        .and_then(Json::as_str)
        .map(str::to_string);
    let converged = boolean(summary, "summary.", "converged").map_err(|e| key_error(path, e))?;
    let points = match v.get("points") {
        Some(p) => parse_points(p).map_err(|e| key_error(path, e))?,
        None => bail!("{}: key points: missing", path.display()),
    };
    Ok(RunPoints {
        name: String::new(),
        file: path.display().to_string(),
        dim,
        family,
        steady,
        why_not,
        converged,
        points,
    })
}

/// Reads every file, names the runs (their directories, made unique) and
/// checks that they share one dimension.
pub fn read_runs(files: &[PathBuf]) -> Result<Vec<RunPoints>> {
    let mut runs = files
        .iter()
        .map(|f| read_run(f))
        .collect::<Result<Vec<_>>>()?;
    let names = unique_names(&files.iter().map(|f| run_name(f)).collect::<Vec<_>>());
    for (r, n) in runs.iter_mut().zip(names) {
        r.name = n;
    }
    if let Some(first) = runs.first() {
        if let Some(other) = runs.iter().find(|r| r.dim != first.dim) {
            bail!(
                "{}: summary.dim is {}, but {} has {}: all runs must have the same dim",
                other.file,
                other.dim,
                first.file,
                first.dim
            );
        }
    }
    Ok(runs)
}

/// The points Fig. 2 shows: every point of the steady runs, with its run
/// and family.
fn scaling_points(table: &Table) -> Vec<ScalingPoint> {
    let mut out = Vec::new();
    for (run, points) in table.runs.iter().zip(&table.points) {
        if !run.pooled {
            continue;
        }
        for p in points {
            let Some(phi) = p.phi else { continue };
            let pair = |v: Option<f64>, e: Option<f64>| v.map(|v| (v, e));
            out.push(ScalingPoint {
                run: run.name.clone(),
                family: run.family.clone(),
                phi,
                phi_se: p.phi_se,
                values: [
                    pair(p.fluidity_scaled, p.fluidity_scaled_se),
                    pair(p.dissipation_scaled, p.dissipation_scaled_se),
                    pair(p.conductivity_scaled, p.conductivity_scaled_se),
                    pair(p.mu, p.mu_se),
                ],
            });
        }
    }
    out
}

/// Writes table.json, table.md, points.csv, scalings.svg and (with a font)
/// scalings.png into `dir`, each atomically.
pub fn write_table(dir: &Path, table: &Table) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("creating output directory {}", dir.display()))?;
    let json = serde_json::to_string_pretty(&serde_json::to_value(table)?)?;
    for (name, text) in [
        ("table.json", json + "\n"),
        ("table.md", table.markdown()),
        ("points.csv", table.points_csv()),
    ] {
        write_atomic(&dir.join(name), text.as_bytes())?;
    }
    // Fig. 2: the points of the steady runs (those the table pools), the
    // central fits over their φ ranges, φ₀ and μ₀.
    let points = scaling_points(table);
    let f = &table.fits;
    let fits = [&f.fluidity, &f.dissipation, &f.conductivity, &f.friction].map(|c| {
        c.as_ref().map(|c| ScalingFit {
            a: c.a,
            b: c.b,
            phi_min: c.phi_min,
            phi_max: c.phi_max,
        })
    });
    let svg = scalings_svg(table.dim, &points, &fits, table.phi0, table.mu0);
    write_atomic(&dir.join("scalings.svg"), svg.as_bytes())?;
    match scalings_png(table.dim, &points, &fits, table.phi0, table.mu0) {
        Ok(png) => write_atomic(&dir.join("scalings.png"), &png)?,
        Err(e) => tracing::warn!("scalings.png not written: {e}"),
    }
    Ok(())
}

/// `fit`: exit 0 once the files are written (a missing fit is a status in
/// them), an error (exit 1) on bad input.
pub fn fit(a: &FitArgs) -> Result<i32> {
    let mut settings = a.reference.fit_settings()?;
    let runs = read_runs(&a.files)?;
    if a.extrapolate_reference {
        // Too few homogeneous runs yet (a sweep's table after its first
        // runs): the default reference, said on stderr and in the table
        // (its reference names the homogeneous run used).
        match extrapolated_reference(&runs, a.include_unsteady) {
            Ok(r) => {
                check_reference(r.mu0, r.phi0, "extrapolated mu0", "extrapolated phi0")?;
                settings.reference = Some(r);
            }
            Err(e) => tracing::warn!(
                "--extrapolate-reference: {e}; the reference is the lowest-I homogeneous run instead"
            ),
        }
    }
    let table = if a.include_unsteady {
        aggregate_all(&runs, &settings)?
    } else {
        aggregate(&runs, &settings)?
    };
    write_table(&a.out, &table)?;
    super::print_stdout(&table.summary_text())?;
    Ok(0)
}
