//! LAMMPS beside grainflow: running `lmp` on a directory written by
//! `grainflow_sim::export` and reading what it printed (the thermo table,
//! the `Loop time` line, the final-state dump), and the same figures from a
//! grainflow [`System`] (the contacts' mean overlap), for the comparisons of
//! `simulator/tests/lammps.rs` and `simulator/benches/versus_lammps.rs`.
//!
//! The executable is `$GRAINFLOW_LMP`, else `lmp` on `PATH` (Debian's
//! `lammps` package); `mpirun` on `PATH` runs it on several ranks.

use grainflow_sim::export::{FINAL_DUMP, INPUT_FILE};
use grainflow_sim::math::Dim;
use grainflow_sim::system::System;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The environment variable naming the LAMMPS executable.
pub const LMP_ENV: &str = "GRAINFLOW_LMP";
/// The log file [`run`] has LAMMPS write in the export directory.
pub const LOG_FILE: &str = "log.lammps";

fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// The LAMMPS executable, or why there is none.
pub fn lmp() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os(LMP_ENV) {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(format!("{LMP_ENV}={} is not a file", p.display()))
        };
    }
    on_path("lmp").ok_or_else(|| {
        format!("LAMMPS is not installed: no `lmp` on PATH (install the Debian package `lammps`, or set {LMP_ENV} to the executable)")
    })
}

/// `mpirun`, when there is one on `PATH`.
pub fn mpirun() -> Option<PathBuf> {
    on_path("mpirun")
}

/// What one LAMMPS run printed.
#[derive(Clone, Debug)]
pub struct Log {
    /// The version line's date, `29 Sep 2021 - Update 2` (empty if none).
    pub version: String,
    /// Thermo column names as LAMMPS prints them (`Step`, `v_kinetic`, ...).
    pub columns: Vec<String>,
    /// Thermo rows, one per printed step.
    pub rows: Vec<Vec<f64>>,
    /// `Loop time of T on P procs for S steps with N atoms`: T, seconds.
    pub loop_seconds: f64,
    /// P.
    pub procs: u64,
    /// S.
    pub steps: u64,
    /// N.
    pub atoms: u64,
}

impl Log {
    /// The value of `column` at `step`.
    pub fn get(&self, step: u64, column: &str) -> Result<f64, String> {
        let c = self
            .columns
            .iter()
            .position(|n| n == column)
            .ok_or_else(|| format!("no thermo column {column} (have {:?})", self.columns))?;
        let s = self
            .columns
            .iter()
            .position(|n| n == "Step")
            .ok_or("no Step column")?;
        self.rows
            .iter()
            .find(|r| r[s] == step as f64)
            .map(|r| r[c])
            .ok_or_else(|| format!("no thermo line at step {step}"))
    }

    /// Atom-steps per second of the run (every atom, plates included).
    pub fn atom_steps_per_second(&self) -> f64 {
        self.atoms as f64 * self.steps as f64 / self.loop_seconds
    }
}

/// Reads a LAMMPS log: the thermo table (the header line starting with
/// `Step`, then every line of numbers up to `Loop time`) and the
/// `Loop time` line.
pub fn parse_log(text: &str) -> Result<Log, String> {
    let version = text
        .lines()
        .find_map(|l| l.strip_prefix("LAMMPS ("))
        .and_then(|v| v.strip_suffix(')'))
        .unwrap_or_default()
        .to_string();
    let mut lines = text.lines();
    let header = lines
        .by_ref()
        .find(|l| l.trim_start().starts_with("Step "))
        .ok_or("no thermo header (a line starting with Step)")?;
    let columns: Vec<String> = header.split_whitespace().map(str::to_string).collect();
    let mut rows = Vec::new();
    for l in lines {
        if let Some(rest) = l.strip_prefix("Loop time of ") {
            let f: Vec<&str> = rest.split_whitespace().collect();
            // T on P procs for S steps with N atoms
            let field = |k: usize, what: &str| -> Result<&str, String> {
                f.get(k)
                    .copied()
                    .ok_or_else(|| format!("Loop time line without {what}: {l:?}"))
            };
            let bad = |what: &str| format!("Loop time line: bad {what} in {l:?}");
            return Ok(Log {
                version,
                columns,
                rows,
                loop_seconds: field(0, "time")?.parse().map_err(|_| bad("time"))?,
                procs: field(2, "procs")?.parse().map_err(|_| bad("procs"))?,
                steps: field(5, "steps")?.parse().map_err(|_| bad("steps"))?,
                atoms: field(8, "atoms")?.parse().map_err(|_| bad("atoms"))?,
            });
        }
        let values: Result<Vec<f64>, _> = l.split_whitespace().map(str::parse::<f64>).collect();
        match values {
            Ok(v) if v.len() == columns.len() => rows.push(v),
            // Warnings and other lines between thermo lines.
            _ => {}
        }
    }
    Err("no Loop time line: the run did not finish".into())
}

/// Runs `lmp -in in.lammps -log log.lammps -screen none` in `dir` (under
/// `mpirun -np RANKS` when `ranks > 1`) and reads its log. The error
/// carries LAMMPS's last `ERROR` line.
pub fn run(dir: &Path, ranks: usize) -> Result<Log, String> {
    let lmp = lmp()?;
    let mut c = if ranks > 1 {
        let mpirun =
            mpirun().ok_or("no `mpirun` on PATH for a multi-rank run (Debian: openmpi-bin)")?;
        let mut c = Command::new(mpirun);
        c.arg("-np").arg(ranks.to_string()).arg(&lmp);
        c
    } else {
        Command::new(&lmp)
    };
    c.current_dir(dir)
        .args(["-in", INPUT_FILE, "-log", LOG_FILE, "-screen", "none"])
        .env("OMP_NUM_THREADS", "1")
        // Open MPI refuses root without these (a container's CI user).
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    let out = c
        .output()
        .map_err(|e| format!("cannot start {}: {e}", lmp.display()))?;
    let log_path = dir.join(LOG_FILE);
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    if !out.status.success() {
        let error = log
            .lines()
            .rev()
            .find(|l| l.starts_with("ERROR"))
            .map(str::to_string)
            .unwrap_or_else(|| String::from_utf8_lossy(&out.stderr).trim().to_string());
        return Err(format!(
            "LAMMPS failed ({}) in {}: {error}",
            out.status,
            dir.display()
        ));
    }
    parse_log(&log).map_err(|e| format!("{}: {e}", log_path.display()))
}

/// One atom of the final-state dump.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Atom {
    /// Atom type (1 free, 2 bottom plate, 3 top plate).
    pub atom_type: u32,
    /// Centre.
    pub position: [f64; 3],
    /// Velocity.
    pub velocity: [f64; 3],
    /// Spin.
    pub omega: [f64; 3],
}

/// The final-state dump of an export's run, by grain id (atom id − 1).
pub fn final_state(dir: &Path) -> Result<BTreeMap<u32, Atom>, String> {
    let path = dir.join(FINAL_DUMP);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut atoms = BTreeMap::new();
    let mut body = false;
    for l in text.lines() {
        if l.starts_with("ITEM: ATOMS") {
            body = true;
            continue;
        }
        if !body {
            continue;
        }
        let f: Vec<f64> = l
            .split_whitespace()
            .map(str::parse::<f64>)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{}: {e} in {l:?}", path.display()))?;
        if f.len() != 11 {
            return Err(format!("{}: {} fields in {l:?}", path.display(), f.len()));
        }
        atoms.insert(
            f[0] as u32 - 1,
            Atom {
                atom_type: f[1] as u32,
                position: [f[2], f[3], f[4]],
                velocity: [f[5], f[6], f[7]],
                omega: [f[8], f[9], f[10]],
            },
        );
    }
    Ok(atoms)
}

/// grainflow's contacts as the export's thermo counts them (grain–grain
/// pairs with overlap `δ > 0`, plate–plate pairs never listed, walls not
/// counted) and their mean overlap.
pub fn mean_overlap<D: Dim>(sys: &System<D>) -> (u64, f64) {
    let (mut n, mut sum) = (0u64, 0.0);
    sys.for_each_contact(|c| {
        if c.overlap > 0.0 {
            n += 1;
            sum += c.overlap;
        }
    });
    (n, if n > 0 { sum / n as f64 } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_reads_back_its_thermo_table_and_loop_time() {
        let text = "LAMMPS (29 Sep 2021 - Update 2)\nStep Time v_kinetic \n       0 0 0 \nWARNING: something\n      10 2 6.5e-09 \nLoop time of 0.0185656 on 2 procs for 10 steps with 257 atoms\n\nPerformance: ...\n";
        let log = parse_log(text).unwrap();
        assert_eq!(log.columns, ["Step", "Time", "v_kinetic"]);
        assert_eq!(log.rows.len(), 2);
        assert_eq!(log.get(10, "v_kinetic").unwrap(), 6.5e-9);
        assert!(log.get(5, "v_kinetic").is_err());
        assert!(log.get(10, "v_other").is_err());
        assert_eq!((log.procs, log.steps, log.atoms), (2, 10, 257));
        assert_eq!(log.loop_seconds, 0.0185656);
        assert_eq!(log.version, "29 Sep 2021 - Update 2");
        assert!(parse_log("Step A\n1 2\n").is_err());
    }
}
