//! Export of a run to LAMMPS (simulator/README.md, Commands, `export-lammps`):
//! a data file and an input script that make LAMMPS's GRANULAR package
//! (`pair_style granular`, checked against the 29 Sep 2021 stable release)
//! run the same physics as a [`Setup`], so that the two engines can be
//! compared step for step (`simulator/tests/lammps.rs`) and timed against
//! each other (`benches/versus_lammps.rs`).
//!
//! [`export_lammps`] writes `DIR/data.lammps` ([`data_file`]) and
//! `DIR/in.lammps` ([`input_script`]); both builders are pure functions of
//! the setup. Everything LAMMPS cannot be made to do is an [`Unsupported`]
//! error naming the file, never a silent approximation.
//!
//! # The mapping
//!
//! | grainflow (simulator/README.md) | LAMMPS |
//! |---|---|
//! | units: `d`, `E*`, `ρ` arbitrary and consistent | `units lj` (every conversion factor 1) |
//! | free grain, bottom plate, top plate | atom types 1, 2, 3; groups `free`, `bottom`, `top` |
//! | grain id | atom id = grain id + 1 |
//! | periodic axis; bounded axis | `p`; `f` (a centre leaving the box is LAMMPS's lost atom, grainflow's box guard), `m` when there are plates (the top plate moves) |
//! | 3D sphere `m = ρπd³/6`, `I = m d²/10` | `atom_style sphere` (mass from diameter and density), `fix nve/sphere` (`I = 0.4 m r²`) |
//! | 2D disk `m = ρπd²/4`, `I = m d²/8` | `dimension 2`, `set type N density/disc ρ` (`m = π r² ρ`), `fix nve/sphere disc` (`I = 0.5 m r²`), `fix enforce2d` |
//! | Hertz `k_n = (4/3) E* a`, `a = √(R* δ)` | `hertz/material E ν` with the grain modulus `E = 2(1 − ν²) E*` (LAMMPS mixes `E* = 1/(2(1 − ν²)/E)` for two grains of one material) |
//! | dashpot `γ_n = β √(m* k_n)`, `β = c·A(e)` | `damping tsuji` with restitution `e_L`, `A(e_L) = β` (`paper`: `e_L = e`; `tsuji`, `exact`: `e_L` solved, possibly outside `[0, 1]`); `none`: `damping mass_velocity` with coefficient 0 |
//! | clamp `F_n = max(0, F_ne − γ_n v·n)` | `limit_damping` |
//! | Mindlin `k_t = 8 G* a`, `γ_t = A_t γ_n`, incremental force history, unloading rescale `B = min(1, a/a_old)`, Coulomb cap on the total tangential force with `μ_g |F_n|` | `tangential mindlin_rescale/force NULL A_t μ_g` (`NULL`: `k_t = 8 G* a` from `E` and `ν`) |
//! | frictionless law (`μ_g = 0` or `tangential = "none"`) | `tangential linear_nohistory 0 0` (no tangential force, no torque) |
//! | plate grains of infinite mass, `m* = m_free` | plate density `ρ·2^K`, `K ≥ 60` chosen so that every plate grain outweighs the heaviest free grain by `2^56`: then `m_i + m_j` rounds to the plate's mass and LAMMPS's `m* = m_i m_j/(m_i + m_j)` is `m_free` to within one rounding. (`fix freeze`, LAMMPS's own frozen-grain `m*`, zeroes the plate forces the servo reads.) |
//! | plate–plate pairs never evaluated | `neigh_modify exclude type 2 2`, `2 3`, `3 3` |
//! | bottom plate at `(−U, 0, 0)`, rotationless | `fix move linear −U 0 0` |
//! | top plate servo `v_y = (F_y − P A)/γ_sc`, `F_y` the y-force of the free grains on it (positive up) from the last step, `A = L_x L_z` (3D) or `L_x` (2D) | `fix move variable NULL NULL NULL v_zero v_servo_vy v_zero` (`NULL` for z in 2D), `variable servo_vy equal (fcm(top,y)-PA)/γ_sc`: `fix move` evaluates it at the start of a step, from the forces of the step before, as grainflow does |
//! | plates start at `(−U, 0, 0)` and 0 (the velocities of the initial force evaluation) | their data-file velocities |
//! | gravity `g (sin ψ, −cos ψ, 0)` on free grains | `fix gravity g vector sin(ψ) −cos(ψ) 0` on `free` |
//! | flat walls (static, infinite mass and radius), frictionless scenes | `fix wall/gran granular` with the pair's damping and clamp and `E = 2(1 − ν) E*` (this LAMMPS's wall mixing, [`wall_youngs_modulus`]), `xplane`/`yplane`/`zplane` on `free`; frictional walls are refused ([`Unsupported::FrictionalWalls`]) |
//! | `dt`, skin `s` mean free diameters, rebuild when a grain moved more than half the skin | `timestep dt`, `neighbor s·d̄ bin`, `neigh_modify delay 0 every 1 check yes` |
//! | velocity Verlet with half-step velocities in the forces | `fix nve/sphere` (the same scheme) |
//!
//! Thermo (`thermo_style custom`, every `thermo_every` steps, `%.17g`):
//! `v_kinetic` and `v_rotational` (free grains, `½ m|v|²` and
//! `½ I|ω|²`, as grainflow's thermo `kinetic`, `rotational`),
//! `v_kinetic_total`, `v_contacts` (grain–grain contacts with `δ > 0`,
//! plate–plate pairs excluded, walls not counted) and `v_mean_overlap` (their
//! mean overlap, `(Σ_i c_i r_i − Σ_pairs |x_i − x_j|)/N_c` with `c_i` the
//! contacts of grain i: `compute contact/atom` and `compute pair/local dist
//! cutoff radius`), and with a top plate `v_top_force` (grainflow's
//! `top_force`), `v_top_velocity` (the servo velocity of the next step) and,
//! with both plates, `v_plate_gap`.
//!
//! # What LAMMPS does differently
//!
//! With friction, two parts of the law are LAMMPS's own and no keyword
//! changes them; [`Exported::notes`] repeats them:
//! - the rotational part of the tangential contact velocity uses the full
//!   radii, `n × (r_i ω_i + r_j ω_j)`, where grainflow uses the branch
//!   vectors `r − δ/2` (simulator/README.md, Contact geometry); the torques
//!   agree (both `r − δ/2`). The difference is of relative order `δ/d` in
//!   the rotational term while a contact sticks, and vanishes while it
//!   slides in a fixed direction;
//! - while a contact slides, LAMMPS's spring keeps `F_t + γ_t v_t`,
//!   grainflow's keeps the friction force `F_t` (simulator/README.md,
//!   Coulomb cap); the two differ on the step a contact sticks again.
//!
//! At a flat wall LAMMPS 2021's `fix wall/gran` departs further (its rolling
//! velocity and torque lever arm are not its pair style's), so frictional
//! walls are not exported.
//!
//! LAMMPS also skips the rotation of the tangential history onto the tangent
//! plane while `|F_te·n| ≤ 1e-10 μ_g |F_n|`, an effect below the rounding of
//! the comparisons.

use crate::contact::{DampingChoice, NormalChoice, TangentialChoice};
use crate::material::{DampingConvention, Material};
use crate::math::{Dim, Vect};
use crate::setup::{Kind, Setup, SetupError};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Name of the data file in the export directory.
pub const DATA_FILE: &str = "data.lammps";
/// Name of the input script in the export directory.
pub const INPUT_FILE: &str = "in.lammps";
/// The final-state dump the input script writes after its run (beside it).
pub const FINAL_DUMP: &str = "final.dump";
/// The largest grain id an export can hold: LAMMPS's atom ids are 32-bit
/// signed integers (its default `smallbig` build) and an atom id is the
/// grain id plus one.
pub const MAX_GRAIN_ID: u32 = i32::MAX as u32 - 1;
/// Plate grains outweigh the heaviest free grain by at least `2^PLATE_MASS_RATIO_LOG2`.
pub const PLATE_MASS_RATIO_LOG2: i32 = 56;
/// The plate density is `ρ·2^K` with `K` at least this.
pub const PLATE_DENSITY_LOG2_MIN: i32 = 60;
/// Atom type of free grains.
pub const TYPE_FREE: u32 = 1;
/// Atom type of bottom-plate grains.
pub const TYPE_BOTTOM: u32 = 2;
/// Atom type of top-plate grains.
pub const TYPE_TOP: u32 = 3;
/// The thermo columns of every export, as LAMMPS prints their names.
pub const THERMO_COLUMNS: [&str; 7] = [
    "Step",
    "Time",
    "v_kinetic",
    "v_rotational",
    "v_kinetic_total",
    "v_contacts",
    "v_mean_overlap",
];
/// The thermo columns added when there is a top plate.
pub const TOP_PLATE_COLUMNS: [&str; 2] = ["v_top_force", "v_top_velocity"];
/// The thermo column added when there are both plates.
pub const PLATE_GAP_COLUMN: &str = "v_plate_gap";

/// How the input script runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    /// Steps between thermo lines (at least 1; LAMMPS also prints the last step).
    pub thermo_every: u64,
    /// A title for the files' first lines (a scene name, say).
    pub title: String,
}

/// What [`export_lammps`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Exported {
    /// The data file.
    pub data: PathBuf,
    /// The input script.
    pub input: PathBuf,
    /// Atoms in the data file (every grain, plates included).
    pub atoms: usize,
    /// The documented differences between LAMMPS's law and grainflow's that
    /// apply to this setup (see the module documentation); empty for a
    /// frictionless one.
    pub notes: Vec<&'static str>,
}

/// An export that failed; every message names the file.
#[derive(Debug, Error)]
pub enum ExportError {
    /// The export directory cannot be created.
    #[error("{}: cannot create the export directory: {error}", dir.display())]
    CreateDir {
        /// The directory.
        dir: PathBuf,
        /// Cause.
        error: std::io::Error,
    },
    /// A file cannot be written.
    #[error("{}: cannot write: {error}", file.display())]
    Write {
        /// The file.
        file: PathBuf,
        /// Cause.
        error: std::io::Error,
    },
    /// The setup has something LAMMPS cannot be made to reproduce.
    #[error("{}: cannot export to LAMMPS: {reason}", file.display())]
    Unsupported {
        /// The file that would have held it.
        file: PathBuf,
        /// What cannot be reproduced.
        reason: Unsupported,
    },
}

/// What cannot be written for LAMMPS.
#[derive(Debug, Error, PartialEq)]
pub enum Unsupported {
    /// The setup itself is not simulable.
    #[error("the setup is not simulable: {0}")]
    Setup(#[from] SetupError),
    /// A grain id LAMMPS's 32-bit atom ids cannot hold.
    #[error("grain id {id} is above {max}: LAMMPS atom ids are 32-bit (atom id = grain id + 1)")]
    IdTooLarge {
        /// The id.
        id: u32,
        /// The largest exportable id.
        max: u32,
    },
    /// A grain centre outside the box along a bounded axis without plates
    /// (LAMMPS would not read it in).
    #[error("grain {id}: its {axis} = {position} lies outside the box [0, {length}) along that bounded axis")]
    OutsideBox {
        /// Grain id.
        id: u32,
        /// `x`, `y` or `z`.
        axis: char,
        /// Its coordinate.
        position: f64,
        /// Box length.
        length: f64,
    },
    /// A damping prefactor no restitution of LAMMPS's `tsuji` damping reaches.
    #[error("damping: beta = c*A(e) = {beta} is outside [{min}, {max}], what LAMMPS's tsuji damping reaches for restitutions in [-1, 1]")]
    Damping {
        /// The prefactor `β`.
        beta: f64,
        /// Smallest reachable (restitution 1).
        min: f64,
        /// Largest reachable (restitution −1).
        max: f64,
    },
    /// Frictional flat walls.
    #[error("frictional flat walls: LAMMPS's fix wall/gran (29 Sep 2021) does not apply its pair style's tangential law at a wall (the rolling velocity and the torque's lever arm differ: an oblique impact at 20 degrees leaves 67% more rotational energy than grainflow's); walls export only with friction = 0")]
    FrictionalWalls,
    /// A thermo interval of zero.
    #[error("thermo every 0 steps: the interval must be at least 1")]
    ThermoEvery,
}

/// Writes `dir/data.lammps` and `dir/in.lammps` for `steps` steps of
/// `setup` (the directory is created if needed).
pub fn export_lammps<D: Dim>(
    setup: &Setup<D>,
    steps: u64,
    dir: &Path,
    options: &ExportOptions,
) -> Result<Exported, ExportError> {
    let data = dir.join(DATA_FILE);
    let input = dir.join(INPUT_FILE);
    let data_text =
        data_file(setup, &options.title).map_err(|reason| ExportError::Unsupported {
            file: data.clone(),
            reason,
        })?;
    let input_text =
        input_script(setup, steps, options).map_err(|reason| ExportError::Unsupported {
            file: input.clone(),
            reason,
        })?;
    std::fs::create_dir_all(dir).map_err(|error| ExportError::CreateDir {
        dir: dir.to_path_buf(),
        error,
    })?;
    for (file, text) in [(&data, &data_text), (&input, &input_text)] {
        std::fs::write(file, text).map_err(|error| ExportError::Write {
            file: file.clone(),
            error,
        })?;
    }
    Ok(Exported {
        data,
        input,
        atoms: setup.grains.len(),
        notes: notes(&setup.material),
    })
}

/// The differences between LAMMPS's law and grainflow's that apply to `material`.
pub fn notes(material: &Material) -> Vec<&'static str> {
    if !frictional(material) {
        return Vec::new();
    }
    vec![
        "LAMMPS's pair granular takes the rotational part of the tangential contact velocity with the full radii, n x (r_i w_i + r_j w_j); grainflow with the branch vectors r - delta/2 (simulator/README.md, Contact geometry): a relative difference of order delta/d while a contact sticks",
        "while a contact slides, LAMMPS's mindlin force history keeps F_t + gamma_t v_t, grainflow's spring the friction force F_t (simulator/README.md, Coulomb cap): they differ on the step a contact sticks again",
    ]
}

/// Whether grainflow runs `material` with a tangential force.
fn frictional(material: &Material) -> bool {
    material.friction > 0.0 && material.contact.tangential == TangentialChoice::Mindlin
}

/// A number as LAMMPS reads it back to the same bits (Rust's shortest
/// round-trip form, with an exponent outside `[1e-5, 1e16)`).
fn num(x: f64) -> String {
    format!("{x:?}")
}

/// The box of the export: per axis its bounds and LAMMPS boundary letter.
struct BoxLayout {
    bounds: [(f64, f64); 3],
    boundary: [char; 3],
}

fn box_layout<D: Dim>(setup: &Setup<D>) -> Result<BoxLayout, Unsupported> {
    let plates = setup.grains.iter().any(|g| g.kind != Kind::Free);
    let mut bounds = [(-0.5, 0.5); 3];
    let mut boundary = ['p'; 3];
    let d_max = setup.max_diameter();
    for k in 0..D::DIM {
        let l = setup.box_lengths.get(k);
        bounds[k] = (0.0, l);
        if setup.periodic[k] {
            continue;
        }
        if plates {
            // Shrink-wrapped with the box as its minimum: the top plate may
            // move out of it. The bounds cover every centre.
            boundary[k] = 'm';
            let lo = setup
                .grains
                .iter()
                .map(|g| g.position.get(k))
                .fold(0.0, f64::min);
            let hi = setup
                .grains
                .iter()
                .map(|g| g.position.get(k))
                .fold(f64::NEG_INFINITY, f64::max);
            if lo < 0.0 {
                bounds[k].0 = lo - d_max;
            }
            if hi >= l {
                bounds[k].1 = hi + d_max;
            }
        } else {
            boundary[k] = 'f';
            if let Some(g) = setup.grains.iter().find(|g| {
                let x = g.position.get(k);
                !(0.0..l).contains(&x)
            }) {
                return Err(Unsupported::OutsideBox {
                    id: g.id,
                    axis: AXES[k],
                    position: g.position.get(k),
                    length: l,
                });
            }
        }
    }
    Ok(BoxLayout { bounds, boundary })
}

const AXES: [char; 3] = ['x', 'y', 'z'];

/// A grain's centre as grainflow wraps it at its first list build
/// (`x − ⌊x/L⌋ L` along periodic axes).
fn wrapped<D: Dim>(setup: &Setup<D>, position: D::Vector) -> [f64; 3] {
    let mut x = position.to_array3();
    for k in 0..D::DIM {
        if setup.periodic[k] {
            let l = setup.box_lengths.get(k);
            let w = (x[k] / l).floor();
            if w != 0.0 {
                x[k] -= w * l;
            }
        }
    }
    x
}

/// The density of the plate grains: `ρ·2^K`, `K ≥ 60`, with every plate
/// grain at least `2^56` times heavier than the heaviest free grain (the
/// module documentation says why). `ρ` when there are no plates.
pub fn plate_density<D: Dim>(setup: &Setup<D>) -> f64 {
    let rho = setup.material.density;
    let vol = |d: f64| D::grain_volume(0.5 * d);
    let free_max = setup
        .grains
        .iter()
        .filter(|g| g.kind == Kind::Free)
        .map(|g| vol(g.diameter))
        .fold(0.0, f64::max);
    let plate_min = setup
        .grains
        .iter()
        .filter(|g| g.kind != Kind::Free)
        .map(|g| vol(g.diameter))
        .fold(f64::INFINITY, f64::min);
    if !plate_min.is_finite() {
        return rho;
    }
    let ratio = (free_max / plate_min).max(1.0);
    let k = (PLATE_MASS_RATIO_LOG2 + ratio.log2().ceil() as i32).max(PLATE_DENSITY_LOG2_MIN);
    rho * 2f64.powi(k)
}

fn atom_type(kind: Kind) -> u32 {
    match kind {
        Kind::Free => TYPE_FREE,
        Kind::BottomPlate => TYPE_BOTTOM,
        Kind::TopPlate => TYPE_TOP,
    }
}

/// The data file (`atom_style sphere`): the box, one atom per grain
/// (`id type diameter density x y z`, ids = grain id + 1, centres wrapped
/// as grainflow wraps them), and the velocities (`id vx vy vz wx wy wz`):
/// free grains their own, bottom-plate grains `(−U, 0, 0)`, top-plate grains
/// 0, no plate grain spinning. 2D: `z = 0` and the spin about z.
pub fn data_file<D: Dim>(setup: &Setup<D>, title: &str) -> Result<String, Unsupported> {
    setup.validate()?;
    let layout = box_layout(setup)?;
    if let Some(g) = setup.grains.iter().find(|g| g.id > MAX_GRAIN_ID) {
        return Err(Unsupported::IdTooLarge {
            id: g.id,
            max: MAX_GRAIN_ID,
        });
    }
    let rho = setup.material.density;
    let rho_plate = plate_density(setup);
    let title: String = title
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    let mut s = String::new();
    let w = &mut s;
    // Writing into a String cannot fail.
    let _ = writeln!(
        w,
        "LAMMPS data file by grainflow-sim {} export-lammps: {title}",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(w);
    let _ = writeln!(w, "{} atoms", setup.grains.len());
    let _ = writeln!(w, "3 atom types");
    let _ = writeln!(w);
    for (k, (lo, hi)) in layout.bounds.iter().enumerate() {
        let a = AXES[k];
        let _ = writeln!(w, "{} {} {a}lo {a}hi", num(*lo), num(*hi));
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "Atoms # sphere");
    let _ = writeln!(w);
    for g in &setup.grains {
        let x = wrapped(setup, g.position);
        let density = if g.kind == Kind::Free { rho } else { rho_plate };
        let _ = writeln!(
            w,
            "{} {} {} {} {} {} {}",
            u64::from(g.id) + 1,
            atom_type(g.kind),
            num(g.diameter),
            num(density),
            num(x[0]),
            num(x[1]),
            num(x[2])
        );
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "Velocities");
    let _ = writeln!(w);
    for g in &setup.grains {
        let (v, omega) = match g.kind {
            Kind::Free => (g.velocity.to_array3(), g.angular_velocity.to_array3()),
            Kind::BottomPlate => ([-setup.drive.bottom_velocity, 0.0, 0.0], [0.0; 3]),
            Kind::TopPlate => ([0.0; 3], [0.0; 3]),
        };
        let _ = writeln!(
            w,
            "{} {} {} {} {} {} {}",
            u64::from(g.id) + 1,
            num(v[0]),
            num(v[1]),
            num(v[2]),
            num(omega[0]),
            num(omega[1]),
            num(omega[2])
        );
    }
    Ok(s)
}

/// `x^n` by repeated squaring, as LAMMPS's `MathSpecial::powint`.
fn powint(x: f64, n: u32) -> f64 {
    if n == 0 {
        return 1.0;
    }
    if x == 0.0 {
        return 0.0;
    }
    let (mut yy, mut ww, mut nn) = (1.0, x, n);
    while nn != 0 {
        if nn & 1 == 1 {
            yy *= ww;
        }
        nn >>= 1;
        ww *= ww;
    }
    yy
}

/// Tsuji's polynomial `A(e)` as LAMMPS's `pair_coeff ... damping tsuji`
/// evaluates it from the restitution it is given (same operations, same order).
pub fn lammps_tsuji_polynomial(e: f64) -> f64 {
    1.2728 - 4.2783 * e + 11.087 * (e * e) - 22.348 * (e * e * e) + 27.467 * powint(e, 4)
        - 18.022 * powint(e, 5)
        + 4.8218 * powint(e, 6)
}

/// The restitution `e_L` to give LAMMPS's `tsuji` damping so that it uses the
/// prefactor `β` (`A(e_L) = β` to the last bit or the nearest one):
/// bisection on `[−1, 1]`, where `A` decreases strictly from 89.3 to 5.0e-4.
pub fn lammps_restitution(beta: f64) -> Result<f64, Unsupported> {
    let (max, min) = (lammps_tsuji_polynomial(-1.0), lammps_tsuji_polynomial(1.0));
    if !(beta >= min && beta <= max) {
        return Err(Unsupported::Damping { beta, min, max });
    }
    let (mut lo, mut hi) = (-1.0f64, 1.0f64);
    // A(lo) >= beta >= A(hi).
    for _ in 0..2000 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if lammps_tsuji_polynomial(mid) >= beta {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let err = |e: f64| (lammps_tsuji_polynomial(e) - beta).abs();
    Ok(if err(lo) <= err(hi) { lo } else { hi })
}

/// The grain's own Young's modulus `E = 2(1 − ν²) E*` that LAMMPS's
/// `hertz/material` mixes back to `E*` for two grains of one material.
pub fn grain_youngs_modulus(material: &Material) -> f64 {
    let nu = material.poisson_ratio;
    2.0 * (1.0 - nu * nu) * material.effective_youngs_modulus
}

/// The contact model of `pair_coeff * *` (and of `fix wall/gran granular`):
/// normal, damping and tangential sub-models with their coefficients, and
/// `limit_damping`; with a comment line per mapping.
fn contact_model(material: &Material) -> Result<(String, Vec<String>), Unsupported> {
    let mut why = Vec::new();
    let nu = material.poisson_ratio;
    let e_grain = grain_youngs_modulus(material);
    let NormalChoice::Hertz = material.contact.normal;
    let DampingChoice::Tsuji = material.contact.damping;
    let beta = material.damping_beta();
    why.push(format!(
        "normal: Hertz, k_n = (4/3) E* a with E* = {}: hertz/material E = 2(1 - nu^2) E* = {}, nu = {}",
        num(material.effective_youngs_modulus),
        num(e_grain),
        num(nu)
    ));
    let (damp_value, damping) = if beta == 0.0 {
        why.push(format!(
            "damping: '{}' convention, beta = 0 (no dashpot): damping mass_velocity with coefficient 0",
            material.damping.name()
        ));
        (0.0, "mass_velocity")
    } else {
        let e_l = match material.damping {
            // LAMMPS's tsuji damping is the paper's convention literally.
            DampingConvention::Paper => material.restitution,
            _ => lammps_restitution(beta)?,
        };
        why.push(format!(
            "damping: gamma_n = beta sqrt(m* k_n), '{}' convention (c = {}), e = {}, beta = c*A(e) = {}: damping tsuji with restitution e_L = {} (A(e_L) = {})",
            material.damping.name(),
            num(beta / crate::material::tsuji_polynomial(material.restitution)),
            num(material.restitution),
            num(beta),
            num(e_l),
            num(lammps_tsuji_polynomial(e_l))
        ));
        (e_l, "tsuji")
    };
    why.push(
        "clamp: F_n = max(0, F_ne - gamma_n v.n), and the Coulomb cap uses this |F_n|: limit_damping"
            .to_string(),
    );
    let tangential = if frictional(material) {
        why.push(format!(
            "tangential: Mindlin, k_t = 8 G* a (NULL: from E and nu), gamma_t = A_t gamma_n with A_t = {}, incremental force history rescaled by a/a_old on unloading, cap mu_g |F_n| on spring + dashpot with mu_g = {}: tangential mindlin_rescale/force",
            num(material.tangential_damping_ratio),
            num(material.friction)
        ));
        format!(
            "tangential mindlin_rescale/force NULL {} {}",
            num(material.tangential_damping_ratio),
            num(material.friction)
        )
    } else {
        why.push(
            "tangential: none (frictionless law, no torque): tangential linear_nohistory 0 0"
                .to_string(),
        );
        "tangential linear_nohistory 0 0".to_string()
    };
    let model = format!(
        "hertz/material {} {} {} damping {damping} {tangential} limit_damping",
        num(e_grain),
        num(damp_value),
        num(nu)
    );
    Ok((model, why))
}

/// The Young's modulus to give LAMMPS's `fix wall/gran granular
/// hertz/material` so that it uses grainflow's `E*`: the 29 Sep 2021 release
/// mixes a wall contact as `E* = E/(2(1 − ν))` (a frictionless wall bounce
/// matches grainflow's to 1e-15 with it; with the pair's `2(1 − ν²) E*` the
/// contact is 1/(1 − ν) times too stiff), so `E = 2(1 − ν) E*`.
pub fn wall_youngs_modulus(material: &Material) -> f64 {
    2.0 * (1.0 - material.poisson_ratio) * material.effective_youngs_modulus
}

/// The contact model of the frictionless walls' `fix wall/gran granular`:
/// the pair's damping and clamp with [`wall_youngs_modulus`].
fn wall_contact_model(material: &Material) -> Result<String, Unsupported> {
    let (model, _) = contact_model(material)?;
    let pair_e = num(grain_youngs_modulus(material));
    let rest = model
        .strip_prefix(&format!("hertz/material {pair_e} "))
        .unwrap_or(&model);
    Ok(format!(
        "hertz/material {} {rest}",
        num(wall_youngs_modulus(material))
    ))
}

/// The input script: box and atoms from [`DATA_FILE`], the contact law, the
/// integrator, plates and servo, gravity, walls, neighbour lists, thermo and
/// `run steps`, each mapping explained in a comment (see the module
/// documentation).
pub fn input_script<D: Dim>(
    setup: &Setup<D>,
    steps: u64,
    options: &ExportOptions,
) -> Result<String, Unsupported> {
    setup.validate()?;
    if options.thermo_every == 0 {
        return Err(Unsupported::ThermoEvery);
    }
    let layout = box_layout(setup)?;
    let m = &setup.material;
    let (model, why) = contact_model(m)?;
    let has = |k: Kind| setup.grains.iter().any(|g| g.kind == k);
    let (bottom, top) = (has(Kind::BottomPlate), has(Kind::TopPlate));
    let two_d = D::DIM == 2;
    let mut s = String::new();
    let w = &mut s;
    macro_rules! line {
        ($($t:tt)*) => {{
            let _ = writeln!(w, $($t)*);
        }};
    }
    line!(
        "# LAMMPS input by grainflow-sim {} export-lammps: {}",
        env!("CARGO_PKG_VERSION"),
        options
            .title
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect::<String>()
    );
    line!("# Reproduces the grainflow run of the same setup (simulator/README.md is the");
    line!(
        "# contract; simulator/src/export.rs documents every mapping). Run: lmp -in {INPUT_FILE}"
    );
    line!();
    line!("# Arbitrary consistent units: every LAMMPS conversion factor is 1.");
    line!("units           lj");
    line!("dimension       {}", D::DIM);
    line!("atom_style      sphere");
    line!("# Periodic axes p; bounded axes f (a centre leaving the box is an error, as");
    line!("# grainflow's box guard), or m (shrink-wrapped) when plates move along them.");
    line!(
        "boundary        {} {} {}",
        layout.boundary[0],
        layout.boundary[1],
        layout.boundary[2]
    );
    line!("# Pair granular needs the velocities of ghost atoms.");
    line!("comm_modify     vel yes");
    line!("# Atom ids are grain ids + 1; types: 1 free, 2 bottom plate, 3 top plate.");
    line!("read_data       {DATA_FILE}");
    let rho = m.density;
    let rho_plate = plate_density(setup);
    if two_d {
        line!("# 2D disks: m = rho pi d^2/4 (read_data computed sphere masses).");
        line!("set             type 1 density/disc {}", num(rho));
        if bottom || top {
            line!("set             type 2*3 density/disc {}", num(rho_plate));
        }
    }
    line!("group           free type 1");
    line!("group           bottom type 2");
    line!("group           top type 3");
    line!();
    line!("# Contact law (simulator/README.md, Contact law):");
    for l in &why {
        line!("#   {l}");
    }
    if frictional(m) {
        line!("# Not reproducible by any keyword (simulator/src/export.rs, What LAMMPS does differently):");
        for n in notes(m) {
            line!("#   {n}");
        }
    }
    line!("pair_style      granular");
    line!("pair_coeff      * * {model}");
    line!();
    let mean_d = setup.mean_diameter();
    let skin = setup.skin * mean_d;
    line!(
        "# Verlet skin {} mean free diameters ({}); a rebuild when a grain moved more than half of it.",
        num(setup.skin),
        num(mean_d)
    );
    line!("neighbor        {} bin", num(skin));
    if bottom || top {
        line!("# Pairs of two plate grains are never evaluated.");
        line!("neigh_modify    delay 0 every 1 check yes exclude type 2 2 exclude type 2 3 exclude type 3 3");
    } else {
        line!("neigh_modify    delay 0 every 1 check yes");
    }
    line!("timestep        {}", num(setup.dt));
    line!();
    line!(
        "# Velocity Verlet with rotation on the free grains (I = {} m r^2).",
        if two_d { "0.5" } else { "0.4" }
    );
    if two_d {
        line!("fix             integrate free nve/sphere disc");
    } else {
        line!("fix             integrate free nve/sphere");
    }
    if bottom || top {
        line!("# Plate grains: infinite mass in contacts (m* = m_free): density rho*2^K with");
        line!(
            "# K = {} ({}), so that m_free + m_plate rounds to m_plate. Rigid,",
            (rho_plate / rho).log2().round(),
            num(rho_plate)
        );
        line!("# rotationless, moved by fix move only.");
    }
    if bottom {
        line!(
            "# Bottom plate at (-U, 0, 0), U = {}.",
            num(setup.drive.bottom_velocity)
        );
        line!(
            "fix             bottom_plate bottom move linear {} 0 0",
            num(-setup.drive.bottom_velocity)
        );
    }
    if top {
        let cross: f64 = (0..D::DIM)
            .filter(|&k| k != 1)
            .map(|k| setup.box_lengths.get(k))
            .product();
        let target = setup.drive.pressure * cross;
        line!("# Top plate servo v_y = (F_y - P A)/gamma_sc: F_y the y-force of the grains on it");
        line!(
            "# (positive up) after the last step, P = {}, A = {} ({}), gamma_sc = {};",
            num(setup.drive.pressure),
            num(cross),
            if two_d { "L_x" } else { "L_x L_z" },
            num(setup.drive.servo_damping)
        );
        line!("# fix move evaluates the variable at the start of each step. No x or z motion.");
        line!("variable        servo_zero equal 0");
        line!(
            "variable        servo_vy equal (fcm(top,y)-{})/{}",
            num(target),
            num(setup.drive.servo_damping)
        );
        line!(
            "fix             top_plate top move variable NULL NULL NULL v_servo_zero v_servo_vy {}",
            if two_d { "NULL" } else { "v_servo_zero" }
        );
    }
    let g = setup.drive.gravity;
    let gmag = g.norm();
    if gmag > 0.0 {
        let gv = g.to_array3();
        line!("# Gravity g (sin psi, -cos psi, 0) on the free grains.");
        line!(
            "fix             gravity free gravity {} vector {} {} {}",
            num(gmag),
            num(gv[0] / gmag),
            num(gv[1] / gmag),
            num(gv[2] / gmag)
        );
    }
    if !setup.walls.is_empty() {
        if frictional(m) {
            return Err(Unsupported::FrictionalWalls);
        }
        let wall_model = wall_contact_model(m)?;
        line!(
            "# Flat walls: static, infinite mass and radius, the pair's law with R* = r, m* = m."
        );
        line!(
            "# This LAMMPS's fix wall/gran mixes hertz/material as E* = E/(2(1 - nu)), not as its"
        );
        line!(
            "# pair style: E = 2(1 - nu) E* = {} gives grainflow's E*.",
            num(wall_youngs_modulus(m))
        );
        for k in 0..D::DIM {
            let on_axis: Vec<_> = setup.walls.iter().filter(|w| w.axis == k).collect();
            if on_axis.is_empty() {
                continue;
            }
            let lo = if on_axis.iter().any(|w| w.min_side) {
                "0".to_string()
            } else {
                "NULL".to_string()
            };
            let hi = if on_axis.iter().any(|w| !w.min_side) {
                num(setup.box_lengths.get(k))
            } else {
                "NULL".to_string()
            };
            line!(
                "fix             walls_{a} free wall/gran granular {wall_model} {a}plane {lo} {hi}",
                a = AXES[k]
            );
        }
    }
    if two_d {
        line!("# 2D: no z motion, rotation about z only (last, after every force).");
        line!("fix             planar free enforce2d");
    }
    line!();
    line!("# Thermo: free-grain kinetic and rotational energy (grainflow's thermo kinetic,");
    line!("# rotational); grain-grain contacts with overlap > 0 and their mean overlap,");
    line!("# (sum_i c_i r_i - sum_pairs |x_i - x_j|)/N_c (c_i: contacts of grain i).");
    line!("compute         gf_atom all property/atom omegax omegay omegaz radius mass");
    line!(
        "variable        gf_erot atom {}*0.5*c_gf_atom[5]*c_gf_atom[4]^2*(c_gf_atom[1]^2+c_gf_atom[2]^2+c_gf_atom[3]^2)",
        if two_d { "0.5" } else { "0.4" }
    );
    line!("compute         gf_ke free ke");
    line!("compute         gf_erot free reduce sum v_gf_erot");
    line!("compute         gf_contact all contact/atom");
    line!("compute         gf_dist all pair/local dist cutoff radius");
    line!("compute         gf_dist_sum all reduce sum c_gf_dist");
    line!("variable        gf_cr atom c_gf_contact*c_gf_atom[4]");
    line!("compute         gf_cr_sum all reduce sum v_gf_cr");
    line!("compute         gf_c_sum all reduce sum c_gf_contact");
    line!("variable        kinetic equal c_gf_ke");
    line!("variable        rotational equal c_gf_erot");
    line!("variable        kinetic_total equal c_gf_ke+c_gf_erot");
    line!("variable        contacts equal c_gf_c_sum/2");
    line!("variable        mean_overlap equal (c_gf_cr_sum-c_gf_dist_sum)/(v_contacts+(v_contacts==0))");
    // LAMMPS's header names are its keywords, with Step and Time capitalised.
    let keyword = |c: &str| match c {
        "Step" => "step".to_string(),
        "Time" => "time".to_string(),
        v => v.to_string(),
    };
    let mut names: Vec<String> = THERMO_COLUMNS.iter().map(|c| keyword(c)).collect();
    if top {
        line!("# The top plate: grainflow's top_force and top_velocity (the next step's servo).");
        line!("variable        top_force equal fcm(top,y)");
        line!("variable        top_velocity equal v_servo_vy");
        names.extend(TOP_PLATE_COLUMNS.iter().map(|c| c.to_string()));
        if bottom {
            let (gap, xcm0) = plate_gap_terms(setup, rho_plate);
            line!("# The gap between the plates' inner faces, as grainflow's plate_gap:");
            line!("# the initial gap plus the top plate's displacement since step 0.");
            line!(
                "variable        plate_gap equal {}+(xcm(top,y)-{})",
                num(gap),
                num(xcm0)
            );
            names.push(PLATE_GAP_COLUMN.to_string());
        }
    }
    line!("thermo_style    custom {}", names.join(" "));
    line!("thermo_modify   norm no lost error flush yes format float %.17g");
    line!("thermo          {}", options.thermo_every);
    line!("run             {steps}");
    line!();
    line!("# The final state, as grainflow's --final-state: per atom id its type, centre,");
    line!("# velocity and spin.");
    line!("write_dump      all custom {FINAL_DUMP} id type x y z vx vy vz omegax omegay omegaz modify sort id format float %.17g");
    Ok(s)
}

/// grainflow's initial gap between the plates' inner faces, and the top
/// plate's initial centre of mass in y as LAMMPS computes it (`xcm`, masses
/// `ρ_p × volume`), so that `gap + (xcm(top,y) − xcm₀)` is grainflow's
/// `plate_gap`.
fn plate_gap_terms<D: Dim>(setup: &Setup<D>, rho_plate: f64) -> (f64, f64) {
    let top = setup.grains.iter().filter(|g| g.kind == Kind::TopPlate);
    let bottom = setup.grains.iter().filter(|g| g.kind == Kind::BottomPlate);
    let top_face = top
        .clone()
        .map(|g| g.position.get(1) - 0.5 * g.diameter)
        .fold(f64::INFINITY, f64::min);
    let bottom_face = bottom
        .map(|g| g.position.get(1) + 0.5 * g.diameter)
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut my, mut mass) = (0.0, 0.0);
    for g in top {
        let r = 0.5 * g.diameter;
        let m = if D::DIM == 2 {
            std::f64::consts::PI * r * r * rho_plate
        } else {
            4.0 * std::f64::consts::PI / 3.0 * r * r * r * rho_plate
        };
        my += m * g.position.get(1);
        mass += m;
    }
    (top_face - bottom_face, my / mass)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{D2, D3, V2, V3};
    use crate::setup::{Drive, GrainInit, Wall};

    /// A data file read back: the box and, per atom id, its type, diameter,
    /// density, position, velocity and spin.
    struct Parsed {
        atoms: usize,
        types: usize,
        bounds: Vec<(f64, f64)>,
        atom: std::collections::BTreeMap<u64, (u32, f64, f64, [f64; 3])>,
        velocity: std::collections::BTreeMap<u64, ([f64; 3], [f64; 3])>,
    }

    fn parse(text: &str) -> Parsed {
        let mut p = Parsed {
            atoms: 0,
            types: 0,
            bounds: Vec::new(),
            atom: Default::default(),
            velocity: Default::default(),
        };
        let mut section = "";
        for line in text.lines().skip(1) {
            let line = line.split('#').next().unwrap().trim();
            if line.is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split_whitespace().collect();
            let x = |k: usize| f[k].parse::<f64>().unwrap();
            match f.as_slice() {
                ["Atoms"] => section = "atoms",
                ["Velocities"] => section = "velocities",
                [n, "atoms"] => p.atoms = n.parse().unwrap(),
                [n, "atom", "types"] => p.types = n.parse().unwrap(),
                [_, _, lo, hi] if lo.ends_with("lo") && hi.ends_with("hi") => {
                    p.bounds.push((x(0), x(1)))
                }
                _ if section == "atoms" => {
                    assert_eq!(f.len(), 7, "{line}");
                    p.atom.insert(
                        f[0].parse().unwrap(),
                        (f[1].parse().unwrap(), x(2), x(3), [x(4), x(5), x(6)]),
                    );
                }
                _ if section == "velocities" => {
                    assert_eq!(f.len(), 7, "{line}");
                    p.velocity.insert(
                        f[0].parse().unwrap(),
                        ([x(1), x(2), x(3)], [x(4), x(5), x(6)]),
                    );
                }
                _ => panic!("unexpected line {line:?}"),
            }
        }
        p
    }

    fn grain<D: Dim>(id: u32, kind: Kind, d: f64, x: &[f64], v: &[f64], w: &[f64]) -> GrainInit<D> {
        GrainInit {
            id,
            kind,
            diameter: d,
            position: D::Vector::from_slice(x),
            velocity: D::Vector::from_slice(v),
            angular_velocity: D::AngVector::from_slice(w),
        }
    }

    fn sheared_3d() -> Setup<D3> {
        let g = grain::<D3>;
        Setup {
            material: Material::default(),
            dt: 0.2,
            box_lengths: V3::new(6.0, 9.0, 6.0),
            periodic: [true, false, true],
            walls: Vec::new(),
            grains: vec![
                g(
                    0,
                    Kind::Free,
                    1.1,
                    &[1.0, 3.0, 2.0],
                    &[1e-3, -2e-4, 3e-5],
                    &[0.1, -0.2, 1e-7],
                ),
                // Outside the periodic box on x and z: wrapped.
                g(
                    7,
                    Kind::Free,
                    0.93,
                    &[-0.25, 4.5, 6.5],
                    &[0.0, 0.1, 0.0],
                    &[0.0, 0.0, 0.3],
                ),
                g(
                    3,
                    Kind::BottomPlate,
                    0.9,
                    &[2.0, 0.5, 1.0],
                    &[5.0, 5.0, 5.0],
                    &[1.0, 1.0, 1.0],
                ),
                g(
                    4,
                    Kind::TopPlate,
                    1.05,
                    &[4.0, 8.0, 5.0],
                    &[5.0, 5.0, 5.0],
                    &[1.0, 1.0, 1.0],
                ),
            ],
            drive: Drive {
                bottom_velocity: 3.1e-4,
                pressure: 1e-5,
                servo_damping: 10.0,
                gravity: crate::setup::gravity_vector::<D3>(1e-3, 20.0),
            },
            skin: 0.15,
        }
    }

    #[test]
    fn the_data_file_reads_back_to_the_setup_exactly() {
        let s = sheared_3d();
        let p = parse(&data_file(&s, "probe").unwrap());
        assert_eq!(p.atoms, 4);
        assert_eq!(p.types, 3);
        // y is bounded with plates: shrink-wrapped from the box.
        assert_eq!(p.bounds, vec![(0.0, 6.0), (0.0, 9.0), (0.0, 6.0)]);
        let rho = s.material.density;
        let rho_p = plate_density(&s);
        for g in &s.grains {
            let id = u64::from(g.id) + 1;
            let (ty, d, density, x) = p.atom[&id];
            let (v, w) = p.velocity[&id];
            assert_eq!(d, g.diameter, "grain {}", g.id);
            let mut want = g.position.to_array3();
            for k in [0, 2] {
                want[k] = want[k].rem_euclid(6.0);
            }
            assert_eq!(x, want, "grain {}", g.id);
            match g.kind {
                Kind::Free => {
                    assert_eq!(ty, TYPE_FREE);
                    assert_eq!(density, rho);
                    assert_eq!(v, g.velocity.to_array3());
                    assert_eq!(w, g.angular_velocity.to_array3());
                }
                Kind::BottomPlate => {
                    assert_eq!(ty, TYPE_BOTTOM);
                    assert_eq!(density, rho_p);
                    assert_eq!(v, [-3.1e-4, 0.0, 0.0]);
                    assert_eq!(w, [0.0; 3]);
                }
                Kind::TopPlate => {
                    assert_eq!(ty, TYPE_TOP);
                    assert_eq!(density, rho_p);
                    assert_eq!(v, [0.0; 3]);
                    assert_eq!(w, [0.0; 3]);
                }
            }
        }
        // Wrapped as grainflow wraps: -0.25 -> 5.75, 6.5 -> 0.5.
        assert_eq!(p.atom[&8].3, [5.75, 4.5, 0.5]);
        // Plates outweigh every free grain by 2^56 at least; the density is rho 2^K exactly.
        let k = (rho_p / rho).log2();
        assert_eq!(k, k.round());
        assert!(k >= 60.0);
    }

    #[test]
    fn a_2d_data_file_has_z_zero_and_the_spin_about_z() {
        let g = grain::<D2>;
        let s = Setup::<D2> {
            material: Material {
                friction: 0.0,
                ..Material::default()
            },
            dt: 0.1,
            box_lengths: V2::new(10.0, 10.0),
            periodic: [true, false, true],
            walls: vec![Wall {
                axis: 1,
                min_side: true,
            }],
            grains: vec![
                g(0, Kind::Free, 1.0, &[2.0, 3.0], &[0.1, -0.2], &[0.7]),
                g(1, Kind::Free, 0.8, &[5.0, 0.3], &[0.0, 0.0], &[-1e-9]),
            ],
            drive: Drive::default(),
            skin: 0.15,
        };
        let p = parse(&data_file(&s, "2d").unwrap());
        assert_eq!(p.bounds, vec![(0.0, 10.0), (0.0, 10.0), (-0.5, 0.5)]);
        assert_eq!(p.atom[&1], (1, 1.0, s.material.density, [2.0, 3.0, 0.0]));
        assert_eq!(p.velocity[&1], ([0.1, -0.2, 0.0], [0.0, 0.0, 0.7]));
        assert_eq!(p.velocity[&2], ([0.0, 0.0, 0.0], [0.0, 0.0, -1e-9]));
        let script = input_script(
            &s,
            100,
            &ExportOptions {
                thermo_every: 10,
                title: "2d".into(),
            },
        )
        .unwrap();
        for want in [
            "dimension       2",
            "boundary        p f p",
            "set             type 1 density/disc 1.909859317102744",
            "fix             integrate free nve/sphere disc",
            "fix             planar free enforce2d",
            "fix             walls_y free wall/gran granular hertz/material 1.4 0.7 0.3 damping tsuji tangential linear_nohistory 0 0 limit_damping yplane 0 NULL",
        ] {
            assert!(script.contains(want), "{want:?} missing from\n{script}");
        }
    }

    #[test]
    fn the_script_maps_the_law_plates_servo_and_gravity() {
        let s = sheared_3d();
        let script = input_script(
            &s,
            1000,
            &ExportOptions {
                thermo_every: 100,
                title: "probe".into(),
            },
        )
        .unwrap();
        let e = 2.0 * (1.0 - 0.09) * 1.0;
        for want in [
            "boundary        p m p".to_string(),
            format!("pair_coeff      * * hertz/material {e:?} 0.7 0.3 damping tsuji tangential mindlin_rescale/force NULL 0.25 0.15 limit_damping"),
            "neigh_modify    delay 0 every 1 check yes exclude type 2 2 exclude type 2 3 exclude type 3 3".into(),
            "fix             bottom_plate bottom move linear -0.00031 0 0".into(),
            // P L_x L_z = 1e-5 * 36.
            format!("variable        servo_vy equal (fcm(top,y)-{:?})/10.0", 1e-5 * 36.0),
            "fix             top_plate top move variable NULL NULL NULL v_servo_zero v_servo_vy v_servo_zero".into(),
            "timestep        0.2".into(),
            "run             1000".into(),
            "thermo          100".into(),
        ] {
            assert!(script.contains(&want), "{want:?} missing from\n{script}");
        }
        let psi = 20f64.to_radians();
        let g = format!(
            "fix             gravity free gravity 0.001 vector {:?} {:?} 0.0",
            (1e-3 * psi.sin()) / 1e-3,
            (-1e-3 * psi.cos()) / 1e-3
        );
        assert!(script.contains(&g), "{g:?} missing from\n{script}");
        // The skin in mean free diameters: (1.1 + 0.93)/2 * 0.15.
        assert!(script.contains(&format!(
            "neighbor        {:?} bin",
            0.15 * (1.1 + 0.93) / 2.0
        )));
    }

    #[test]
    fn every_damping_convention_maps_to_the_same_prefactor() {
        for conv in [
            DampingConvention::Paper,
            DampingConvention::Tsuji,
            DampingConvention::Exact,
        ] {
            for e in [0.1, 0.3, 0.5, 0.7, 0.9, 0.99] {
                let m = Material {
                    restitution: e,
                    damping: conv,
                    ..Material::default()
                };
                let beta = m.damping_beta();
                let e_l = match conv {
                    DampingConvention::Paper => e,
                    _ => lammps_restitution(beta).unwrap(),
                };
                // The polynomial cancels (A(0.99) = 6e-4 from terms of order
                // 10): its two evaluation orders differ by a few 1e-15.
                let got = lammps_tsuji_polynomial(e_l);
                assert!(
                    ((got - beta) / beta).abs() < 1e-12,
                    "{conv:?} e = {e}: beta {beta}, LAMMPS {got} at e_L = {e_l}"
                );
            }
        }
        let none = Material {
            damping: DampingConvention::None,
            ..Material::default()
        };
        let (model, _) = contact_model(&none).unwrap();
        assert!(model.contains(" 0.0 0.3 damping mass_velocity "), "{model}");
    }

    #[test]
    fn the_polynomial_decreases_over_the_bisection_range() {
        let mut prev = f64::INFINITY;
        for k in 0..=20_000 {
            let e = -1.0 + 2.0 * k as f64 / 20_000.0;
            let a = lammps_tsuji_polynomial(e);
            assert!(a < prev, "A({e}) = {a} >= {prev}");
            prev = a;
        }
        assert!(lammps_restitution(100.0).is_err());
        assert!(lammps_restitution(1e-6).is_err());
    }

    #[test]
    fn hertz_material_mixes_back_to_the_effective_modulus() {
        // LAMMPS: E* = 1/((1 - nu^2)/E + (1 - nu^2)/E); 8 G* = 8/(2 (2 - nu)(1 + nu)/E * 2).
        for nu in [0.0, 0.2, 0.3, 0.45, -0.3] {
            for es in [1.0, 3.7e4, 1e-3] {
                let m = Material {
                    poisson_ratio: nu,
                    effective_youngs_modulus: es,
                    ..Material::default()
                };
                let e = grain_youngs_modulus(&m);
                let mixed = 1.0 / ((1.0 - nu * nu) / e + (1.0 - nu * nu) / e);
                assert!(
                    ((mixed - es) / es).abs() < 1e-15,
                    "nu {nu} E* {es}: {mixed}"
                );
                let g =
                    1.0 / (2.0 * (2.0 - nu) * (1.0 + nu) / e + 2.0 * (2.0 - nu) * (1.0 + nu) / e);
                let gs = m.effective_shear_modulus();
                assert!(((g - gs) / gs).abs() < 1e-15, "nu {nu}: G {g} vs {gs}");
            }
        }
    }

    #[test]
    fn frictionless_setups_have_no_tangential_force_and_no_notes() {
        let m = Material {
            friction: 0.0,
            ..Material::default()
        };
        let (model, _) = contact_model(&m).unwrap();
        assert!(model.contains("tangential linear_nohistory 0 0"), "{model}");
        assert!(notes(&m).is_empty());
        assert_eq!(notes(&Material::default()).len(), 2);
    }

    #[test]
    fn what_lammps_cannot_take_is_an_error() {
        let mut s = sheared_3d();
        s.grains[0].id = MAX_GRAIN_ID + 1;
        assert!(matches!(
            data_file(&s, "x"),
            Err(Unsupported::IdTooLarge { .. })
        ));
        // A grain outside a bounded box without plates.
        let mut s = sheared_3d();
        s.grains.retain(|g| g.kind == Kind::Free);
        s.grains[1].position.y = 9.5;
        assert_eq!(
            data_file(&s, "x").unwrap_err(),
            Unsupported::OutsideBox {
                id: 7,
                axis: 'y',
                position: 9.5,
                length: 9.0
            }
        );
        let s = sheared_3d();
        assert_eq!(
            input_script(
                &s,
                1,
                &ExportOptions {
                    thermo_every: 0,
                    title: String::new()
                }
            )
            .unwrap_err(),
            Unsupported::ThermoEvery
        );
        let dir = std::env::temp_dir().join(format!("grainflow-export-{}", std::process::id()));
        let mut bad = sheared_3d();
        bad.dt = -1.0;
        let e = export_lammps(
            &bad,
            1,
            &dir,
            &ExportOptions {
                thermo_every: 1,
                title: String::new(),
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("data.lammps: cannot export to LAMMPS: the setup is not simulable"),
            "{e}"
        );
        // Frictional walls.
        let mut walled = sheared_3d();
        walled.grains.retain(|g| g.kind == Kind::Free);
        walled.walls.push(Wall {
            axis: 1,
            min_side: true,
        });
        let e = export_lammps(
            &walled,
            1,
            &dir,
            &ExportOptions {
                thermo_every: 1,
                title: String::new(),
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("in.lammps: cannot export to LAMMPS: frictional flat walls"),
            "{e}"
        );
        assert!(!dir.exists(), "nothing written on an error");
    }
}
