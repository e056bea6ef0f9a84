//! `grainflow-sim`: check, run and benchmark DEM scenes.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use grainflow_sim::math::{Dim, D2, D3};
use grainflow_sim::run::{self, RunOptions};
use grainflow_sim::scene::{default_cache_dir, Scene};
use grainflow_sim::system::System;
use std::io::Write;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "grainflow-sim",
    version,
    about = "Discrete element simulator of dense granular flows"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scene file (TOML).
    scene: PathBuf,
    /// Steps (default: the scene's `time.steps`).
    #[arg(long)]
    steps: Option<u64>,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Thermo records as JSON lines.
    #[arg(long)]
    thermo: Option<PathBuf>,
    /// Run summary as JSON (also printed on stdout).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Final grain states as JSON.
    #[arg(long)]
    final_state: Option<PathBuf>,
    /// Accept a time step above a tenth of the contact time.
    #[arg(long)]
    allow_large_dt: bool,
    /// Directory of cached packings (default: $GRAINFLOW_CACHE or ~/.cache/grainflow).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a scene and print its derived numbers.
    Check {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Accept a time step above a tenth of the contact time.
        #[arg(long)]
        allow_large_dt: bool,
    },
    /// Run a scene.
    Run(RunArgs),
    /// Benchmark: grain-steps per second and ledger drift against dt.
    Bench {
        /// Smaller cells (a quick look; not the reported figures).
        #[arg(long)]
        quick: bool,
        /// Directory of cached packings.
        #[arg(long)]
        cache_dir: Option<PathBuf>,
    },
}

fn main() {
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Check {
            scene,
            allow_large_dt,
        } => check(&scene, allow_large_dt),
        Command::Run(args) => run_cmd(args),
        Command::Bench { quick, cache_dir } => {
            let dir = cache_dir.or_else(default_cache_dir);
            grainflow_sim::bench::run_all(quick, dir.as_deref()).map_err(anyhow::Error::msg)
        }
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn dt_guard(scene: &Scene, allow: bool) -> Result<grainflow_sim::check::Derived> {
    let d = grainflow_sim::check::derive(scene);
    if let Some(max) = d.max_dt {
        if scene.file.time.dt > max && !allow {
            bail!(
                "{}: time.dt = {} is above a tenth of the contact time {:.4} ({}); use dt <= {:.4} or pass --allow-large-dt",
                scene.path,
                scene.file.time.dt,
                d.contact_time.unwrap_or(0.0),
                d.contact_time_basis,
                max
            );
        }
    }
    Ok(d)
}

fn check(path: &std::path::Path, allow: bool) -> Result<()> {
    let scene = Scene::load(path)?;
    let d = dt_guard(&scene, allow)?;
    // Explicit scenes: build the setup first so that grain errors are reported.
    if scene.file.box_.is_some() {
        match scene.file.dim {
            2 => drop(scene.setup::<D2>(None, 1)?),
            _ => drop(scene.setup::<D3>(None, 1)?),
        }
    }
    let f = &scene.file;
    println!(
        "scene {:?} ({}D) from {}: valid",
        f.name,
        f.dim,
        path.display()
    );
    println!(
        "  material: damping {} (beta = c*A = {:.5}), effective restitution {:.4} (target e = {})",
        f.material.damping, d.damping_beta, d.effective_restitution, f.material.restitution
    );
    match d.contact_time {
        Some(tc) => println!(
            "  contact time {:.4} ({}), dt = {} -> {:.1} steps per contact (limit dt <= {:.4})",
            tc,
            d.contact_time_basis,
            f.time.dt,
            d.steps_per_contact.unwrap_or(0.0),
            d.max_dt.unwrap_or(0.0)
        ),
        None => println!("  contact time: {}", d.contact_time_basis),
    }
    if let Some(i) = d.expected_inertial_number {
        println!("  expected inertial number I = U/H d sqrt(rho/P) = {i:.3e}");
    }
    println!(
        "  about {} grains, memory about {:.1} MiB, {} steps",
        d.estimated_grains,
        d.memory_bytes as f64 / (1024.0 * 1024.0),
        f.time.steps
    );
    Ok(())
}

fn run_cmd(args: RunArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    dt_guard(&scene, args.allow_large_dt)?;
    let cache = args.cache_dir.clone().or_else(default_cache_dir);
    match scene.file.dim {
        2 => run_dim::<D2>(&scene, &args, cache),
        _ => run_dim::<D3>(&scene, &args, cache),
    }
}

fn run_dim<D: Dim>(scene: &Scene, args: &RunArgs, cache: Option<PathBuf>) -> Result<()> {
    let setup = scene.setup::<D>(cache.as_deref(), args.threads)?;
    let mut sys =
        System::new(&setup, args.threads).with_context(|| format!("{}: setting up", scene.path))?;
    let opts = RunOptions {
        steps: args.steps.unwrap_or(scene.file.time.steps),
        thermo_every: scene.file.output.thermo_every,
        progress: !args.quiet,
        average_after: None,
    };
    let mut out: Option<std::io::BufWriter<std::fs::File>> = match &args.thermo {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p)
                .with_context(|| format!("creating thermo file {}", p.display()))?,
        )),
        None => None,
    };
    let result = run::run(&mut sys, &scene.file.name, &opts, |t| match out.as_mut() {
        Some(w) => run::write_thermo_line(w, t),
        None => Ok(()),
    });
    if let Some(w) = out.as_mut() {
        w.flush().context("writing thermo file")?;
    }
    let s = result.with_context(|| format!("{}: run failed", scene.path))?;
    let json = serde_json::to_string_pretty(&s)?;
    println!("{json}");
    if let Some(p) = &args.summary {
        std::fs::write(p, &json).with_context(|| format!("writing summary {}", p.display()))?;
    }
    if let Some(p) = &args.final_state {
        let v = serde_json::json!({ "grains": run::final_state(&sys) });
        std::fs::write(p, serde_json::to_string(&v)?)
            .with_context(|| format!("writing final state {}", p.display()))?;
    }
    Ok(())
}
