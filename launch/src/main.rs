//! `grainflow`: with no arguments, runs the embedded quickstart scene (a 3D
//! simple shear) with the simulator library and writes its outputs to
//! `runs/<name>-<unix time>/` (the resolved scene, thermo records, summary and
//! final state). `grainflow SCENE` runs another scene the same way.
//!
//! The launcher that starts the simulator and the analyzer side by side comes
//! with the analyzer; until then this runs the simulator alone.

use anyhow::{Context, Result};
use grainflow_sim::math::{Dim, D2, D3};
use grainflow_sim::run::{self, RunOptions};
use grainflow_sim::scene::{default_cache_dir, Scene};
use grainflow_sim::system::System;
use std::io::Write;
use std::path::{Path, PathBuf};

const QUICKSTART: &str = include_str!("../scenes/quickstart.toml");

fn main() {
    if let Err(e) = real_main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let arg = std::env::args().nth(1);
    let scene = match &arg {
        Some(p) => Scene::load(Path::new(p))?,
        None => Scene::parse(QUICKSTART, "launch/scenes/quickstart.toml (embedded)")?,
    };
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let dir = PathBuf::from("runs").join(format!("{}-{stamp}", scene.file.name));
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating run directory {}", dir.display()))?;
    std::fs::write(dir.join("scene.toml"), &scene.text).context("writing the resolved scene")?;
    eprintln!(
        "grainflow: scene {:?}, outputs in {}",
        scene.file.name,
        dir.display()
    );
    match scene.file.dim {
        2 => run_in::<D2>(&scene, &dir)?,
        _ => run_in::<D3>(&scene, &dir)?,
    }
    eprintln!(
        "grainflow: done; outputs: {}/{{scene.toml, thermo.jsonl, summary.json, final_state.json}}",
        dir.display()
    );
    Ok(())
}

fn run_in<D: Dim>(scene: &Scene, dir: &Path) -> Result<()> {
    let cache = default_cache_dir();
    eprintln!("grainflow: preparing the packing (cached after the first run)...");
    let setup = scene.setup::<D>(cache.as_deref(), 0)?;
    let mut sys = System::new(&setup, 0).with_context(|| format!("{}: setting up", scene.path))?;
    let opts = RunOptions {
        steps: scene.file.time.steps,
        thermo_every: scene.file.output.thermo_every,
        progress: true,
        average_after: None,
    };
    let thermo_path = dir.join("thermo.jsonl");
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(&thermo_path).context("creating thermo.jsonl")?,
    );
    let summary = run::run(&mut sys, &scene.file.name, &opts, |t| {
        run::write_thermo_line(&mut w, t)
    });
    w.flush().context("writing thermo.jsonl")?;
    let summary = summary.with_context(|| format!("{}: run failed", scene.path))?;
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(dir.join("summary.json"), &json).context("writing summary.json")?;
    let fs = serde_json::json!({ "grains": run::final_state(&sys) });
    std::fs::write(dir.join("final_state.json"), serde_json::to_string(&fs)?)
        .context("writing final_state.json")?;
    println!("{json}");
    Ok(())
}
