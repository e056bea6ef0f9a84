//! Generated shear cells: a seeded dense random packing cut into rough plates
//! and a free granular layer (simulator/README.md, Scenes), cached on disk by its parameters.
//!
//! Protocol (deterministic from the seed):
//! 1. diameters uniform in `1 ± polydispersity`, count `M` chosen so that the
//!    free layer holds `grains` grains and each plate is at least
//!    `plate_thickness · d_max` thick, with one diameter of margin;
//! 2. random sequential addition without overlaps at packing fraction 0.30
//!    (3D) or 0.45 (2D) in a box periodic on every axis, cross-section fixed;
//! 3. strongly damped (`exact` damping at `e = 0.2`) DEM with the scene's
//!    grain friction and
//!    uniaxial affine compression along y, the rate proportional to the
//!    shortfall of the contact stress `σ_yy` below the preparation pressure
//!    (the scene's `P`, or `1e-5 E*` when it has none), with a velocity quench
//!    every cycle of 50 steps; inside ±3 % of it the box is held still, and the
//!    preparation ends when the kinetic energy has stayed below 1 % of the
//!    stored elastic energy for five consecutive cycles inside the band;
//! 4. y-periodicity is dropped at `y = 0`: grains with centres below the plate
//!    thickness form the bottom plate, the next `grains` grains in y order are
//!    free, the rest form the top plate.
//!
//! `RUST_LOG=grainflow_sim::packing=debug` logs the compression every 20 cycles.
//!
//! Unlike the SI (gravitational settling of a large pile), the compression is
//! uniaxial without gravity; with the grains' own friction it ends close to
//! (slightly denser than) the sheared steady state, which then dilates a little
//! to its own packing fraction.

use crate::material::{DampingConvention, Material};
use crate::math::{Dim, Vect};
use crate::setup::{Drive, GrainInit, Kind, Setup};
use crate::system::System;
use std::path::Path;

/// Parameters that define a generated cell (the cache key).
#[derive(Clone, Debug, PartialEq)]
pub struct CellParams {
    /// 2 or 3.
    pub dim: usize,
    /// `L_x, L_z` (`L_x` in 2D).
    pub cross_section: Vec<f64>,
    /// Free grains.
    pub grains: usize,
    /// Polydispersity half-width.
    pub polydispersity: f64,
    /// Plate thickness in largest diameters.
    pub plate_thickness: f64,
    /// Seed.
    pub seed: u64,
    /// Imposed pressure of the scene.
    pub pressure: f64,
    /// `E*` (sets overlaps at the preparation pressure).
    pub effective_youngs_modulus: f64,
    /// `ρ`.
    pub density: f64,
    /// Grain friction used during the compression (the scene's `μ_g`).
    pub friction: f64,
}

/// Version of the generation protocol (part of the cache key).
pub const PACKING_VERSION: u32 = 3;

impl CellParams {
    fn key(&self) -> String {
        format!(
            "v{PACKING_VERSION} dim={} cross={:?} n={} poly={:e} plate={:e} seed={} p={:e} E={:e} rho={:e} mu={:e}",
            self.dim,
            self.cross_section,
            self.grains,
            self.polydispersity,
            self.plate_thickness,
            self.seed,
            self.pressure,
            self.effective_youngs_modulus,
            self.density,
            self.friction
        )
    }
    /// Preparation pressure.
    pub fn preparation_pressure(&self) -> f64 {
        if self.pressure > 0.0 {
            self.pressure
        } else {
            1e-5 * self.effective_youngs_modulus
        }
    }
}

/// A generated cell.
#[derive(Clone, Debug)]
pub struct Cell<D: Dim> {
    /// Box lengths (y: the packing height).
    pub box_lengths: D::Vector,
    /// Periodic in x (and z), bounded in y.
    pub periodic: [bool; 3],
    /// Grains: free, bottom plate, top plate.
    pub grains: Vec<GrainInit<D>>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct CacheFile {
    key: String,
    box_lengths: Vec<f64>,
    /// `[kind, diameter, x, y, (z)]` per grain.
    grains: Vec<Vec<f64>>,
}

/// The packings' generator: SplitMix64 (Steele, Lea and Flood 2014; Vigna's
/// reference `splitmix64.c`), a small, fully specified generator whose output
/// is stable across versions. Seed it with [`rand_core::SeedableRng::seed_from_u64`]
/// (the seed is the generator's state) or [`seeded`].
pub use rand_xoshiro::SplitMix64;

/// A SplitMix64 generator whose state is `seed`.
pub fn seeded(seed: u64) -> SplitMix64 {
    <SplitMix64 as rand_core::SeedableRng>::seed_from_u64(seed)
}

/// Uniform numbers on `[0, 1)` from any 64-bit generator: the top 53 bits of
/// the next output times `2^-53` (every value a multiple of `2^-53`).
pub trait Uniform: rand_core::RngCore {
    /// Uniform in `[0, 1)`.
    #[inline]
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

impl<R: rand_core::RngCore + ?Sized> Uniform for R {}

fn fnv1a(s: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// Loads the cell from the cache or generates (and caches) it.
pub fn cell<D: Dim>(
    p: &CellParams,
    cache_dir: Option<&Path>,
    threads: usize,
) -> Result<Cell<D>, String> {
    let key = p.key();
    let file = cache_dir.map(|d| d.join(format!("cell-{:016x}.json", fnv1a(&key))));
    if let Some(f) = &file {
        if let Ok(text) = std::fs::read_to_string(f) {
            match serde_json::from_str::<CacheFile>(&text) {
                Ok(c) if c.key == key => return Ok(from_cache::<D>(&c)),
                _ => tracing::warn!(
                    "warning: ignoring unreadable or foreign packing cache {}",
                    f.display()
                ),
            }
        }
    }
    let c = generate::<D>(p, threads)?;
    if let Some(f) = &file {
        let cf = CacheFile {
            key,
            box_lengths: c.box_lengths.to_vec(),
            grains: c
                .grains
                .iter()
                .map(|g| {
                    let mut v = vec![g.kind as u8 as f64, g.diameter];
                    v.extend(g.position.to_vec());
                    v
                })
                .collect(),
        };
        let write = || -> std::io::Result<()> {
            std::fs::create_dir_all(f.parent().unwrap_or(Path::new(".")))?;
            static WRITERS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let n = WRITERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let tmp = f.with_extension(format!("tmp{}-{n}", std::process::id()));
            std::fs::write(&tmp, serde_json::to_string(&cf).expect("serialisable"))?;
            std::fs::rename(&tmp, f)
        };
        if let Err(e) = write() {
            tracing::warn!("warning: cannot cache the packing in {}: {e}", f.display());
        }
    }
    Ok(c)
}

fn from_cache<D: Dim>(c: &CacheFile) -> Cell<D> {
    let grains = c
        .grains
        .iter()
        .enumerate()
        .map(|(n, v)| GrainInit {
            id: n as u32,
            kind: match v[0] as u8 {
                0 => Kind::Free,
                1 => Kind::BottomPlate,
                _ => Kind::TopPlate,
            },
            diameter: v[1],
            position: D::Vector::from_slice(&v[2..]),
            velocity: D::Vector::default(),
            angular_velocity: D::AngVector::default(),
        })
        .collect();
    let mut periodic = [true; 3];
    periodic[1] = false;
    Cell {
        box_lengths: D::Vector::from_slice(&c.box_lengths),
        periodic,
        grains,
    }
}

/// Oscillation half-period of a d = 1 contact loaded by `P d^{dim−1}` (the
/// "Hertz contact time at the scene's pressure").
pub fn contact_time_at_pressure(dim: usize, pressure: f64, e_star: f64, density: f64) -> f64 {
    let f = pressure; // P d^{dim-1} with d = 1
    let rstar: f64 = 0.25;
    let m = if dim == 3 {
        density * std::f64::consts::PI / 6.0
    } else {
        density * std::f64::consts::PI / 4.0
    };
    let mstar = 0.5 * m;
    let delta = (f / (4.0 / 3.0 * e_star * rstar.sqrt())).powf(2.0 / 3.0);
    let k = 2.0 * e_star * (rstar * delta).sqrt();
    std::f64::consts::PI * (mstar / k).sqrt()
}

fn generate<D: Dim>(p: &CellParams, threads: usize) -> Result<Cell<D>, String> {
    let mut rng = seeded(p.seed ^ 0x6772_6169_6e66_6c6f);
    let dmax = 1.0 + p.polydispersity;
    // The periodic cross-section must hold two of the largest grains (the
    // setup then checks it against the neighbour cut-off): a thinner one
    // would leave the packing's grid without cells.
    for (k, &l) in p.cross_section.iter().enumerate() {
        if !(l.is_finite() && l >= 2.0 * dmax) {
            return Err(format!(
                "cell.cross_section[{k}] = {l:?} is below twice the largest diameter {dmax}"
            ));
        }
    }
    let tp = p.plate_thickness * dmax;
    let area: f64 = p.cross_section.iter().product();
    let phi_est = if D::DIM == 3 { 0.62 } else { 0.82 };
    let vbar = {
        // Mean grain volume for diameters uniform in [a, b].
        let (a, b) = (
            0.5 * (1.0 - p.polydispersity),
            0.5 * (1.0 + p.polydispersity),
        );
        if b - a < 1e-12 {
            D::grain_volume(0.5)
        } else if D::DIM == 3 {
            4.0 / 3.0 * std::f64::consts::PI * (b.powi(4) - a.powi(4)) / (4.0 * (b - a))
        } else {
            std::f64::consts::PI * (b.powi(3) - a.powi(3)) / (3.0 * (b - a))
        }
    };
    let h_free = p.grains as f64 * vbar / (phi_est * area);
    let h_total = h_free + 2.0 * tp + 2.0 * dmax;
    let m = (phi_est * area * h_total / vbar).ceil() as usize;
    let diam: Vec<f64> = (0..m)
        .map(|_| 1.0 + p.polydispersity * (2.0 * rng.uniform() - 1.0))
        .collect();
    let vol: f64 = diam.iter().map(|d| D::grain_volume(0.5 * d)).sum();
    let phi0 = if D::DIM == 3 { 0.30 } else { 0.45 };
    let h0 = vol / (phi0 * area);
    let mut lengths = D::Vector::default();
    lengths.set(0, p.cross_section[0]);
    lengths.set(1, h0);
    if D::DIM == 3 {
        lengths.set(2, p.cross_section[1]);
    }
    let pos = random_sequential_addition::<D>(&diam, lengths, &mut rng)?;
    let prep_p = p.preparation_pressure();
    let material = Material {
        restitution: 0.2,
        damping: DampingConvention::Exact,
        friction: p.friction,
        effective_youngs_modulus: p.effective_youngs_modulus,
        density: p.density,
        ..Material::default()
    };
    let tc = contact_time_at_pressure(D::DIM, prep_p, p.effective_youngs_modulus, p.density);
    let setup = Setup::<D> {
        material,
        dt: tc / 15.0,
        box_lengths: lengths,
        periodic: [true, true, true],
        walls: Vec::new(),
        grains: pos
            .iter()
            .zip(&diam)
            .enumerate()
            .map(|(n, (x, d))| GrainInit {
                id: n as u32,
                kind: Kind::Free,
                diameter: *d,
                position: *x,
                velocity: D::Vector::default(),
                angular_velocity: D::AngVector::default(),
            })
            .collect(),
        drive: Drive::default(),
        skin: 0.3,
    };
    let mut sys = System::new(&setup, threads).map_err(|e| e.to_string())?;
    let cycle = 50;
    let mut settled = 0;
    let mut done = false;
    for cyc in 0..20_000 {
        sys.advance(cycle, |_| {}).map_err(|e| e.to_string())?;
        let l = sys.box_lengths;
        let volume: f64 = (0..D::DIM).map(|k| l.get(k)).product();
        let mut virial = 0.0;
        sys.for_each_contact(|c| {
            virial += c.force.get(1) * (c.branch_j - c.branch_i).get(1);
        });
        let syy = virial / volume;
        let ratio = syy / prep_p;
        let ke_per_grain = sys.stored().kinetic / sys.len() as f64;
        // Kinetic energy below 1 % of the stored elastic energy.
        let quiet = sys.stored().kinetic < 1e-2 * sys.stored().normal_elastic;
        // Inside the ±3 % band the box is held still so the packing can relax.
        let in_band = (ratio - 1.0).abs() < 0.03;
        if in_band && quiet {
            settled += 1;
            if settled >= 5 {
                done = true;
                break;
            }
        } else {
            settled = 0;
        }
        if cyc % 20 == 0 {
            tracing::debug!(
                "cycle {cyc}: sigma_yy/P = {ratio:.4}, ke/grain = {ke_per_grain:.3e}, elastic/grain = {:.3e}, L_y = {:.4}",
                sys.stored().normal_elastic / sys.len() as f64,
                sys.box_lengths.get(1)
            );
        }
        // Strain steps scale with the overlap at the preparation pressure,
        // (P/E*)^{2/3}, so that soft and stiff preparations both converge.
        let fine = (0.2 * (prep_p / p.effective_youngs_modulus).powf(2.0 / 3.0)).min(1e-4);
        let rate = if in_band {
            0.0
        } else if ratio < 1e-3 {
            2e-3
        } else if ratio < 0.5 {
            10.0 * fine
        } else if ratio < 1.0 {
            fine
        } else {
            -fine
        };
        if rate != 0.0 {
            sys.scale_axis(1, 1.0 - rate).map_err(|e| e.to_string())?;
        }
        for v in sys.vel.iter_mut() {
            *v = *v * 0.8;
        }
        for w in sys.omega.iter_mut() {
            *w = *w * 0.8;
        }
    }
    if !done {
        return Err("the compression did not reach the preparation pressure in 10^6 steps".into());
    }
    // Cut: drop y-periodicity at y = 0.
    let h = sys.box_lengths.get(1);
    let mut all: Vec<(f64, f64, D::Vector)> = (0..sys.len())
        .map(|i| {
            let mut x = sys.pos[i];
            for k in 0..D::DIM {
                let lk = sys.box_lengths.get(k);
                x.set(k, x.get(k).rem_euclid(lk));
            }
            (x.get(1), 2.0 * sys.radius[i], x)
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.get(0).total_cmp(&b.2.get(0))));
    let bottom_count = all.iter().take_while(|g| g.0 < tp).count();
    if bottom_count + p.grains >= all.len() {
        return Err(format!(
            "packing too small: {} grains for {} free",
            all.len(),
            p.grains
        ));
    }
    let first_top = all[bottom_count + p.grains].0;
    if h - first_top < tp {
        return Err(format!(
            "the top plate would be {:.3} thick, below {tp:.3}; the packing came out looser than expected",
            h - first_top
        ));
    }
    let mut grains = Vec::with_capacity(all.len());
    let mut id = 0u32;
    let mut push = |range: std::ops::Range<usize>, kind: Kind, grains: &mut Vec<GrainInit<D>>| {
        for g in &all[range] {
            grains.push(GrainInit {
                id,
                kind,
                diameter: g.1,
                position: g.2,
                velocity: D::Vector::default(),
                angular_velocity: D::AngVector::default(),
            });
            id += 1;
        }
    };
    push(
        bottom_count..bottom_count + p.grains,
        Kind::Free,
        &mut grains,
    );
    push(0..bottom_count, Kind::BottomPlate, &mut grains);
    push(
        bottom_count + p.grains..all.len(),
        Kind::TopPlate,
        &mut grains,
    );
    let mut periodic = [true; 3];
    periodic[1] = false;
    Ok(Cell {
        box_lengths: sys.box_lengths,
        periodic,
        grains,
    })
}

/// Random sequential addition of non-overlapping grains in a periodic box
/// (largest first), with a uniform grid for the overlap checks.
fn random_sequential_addition<D: Dim>(
    diam: &[f64],
    l: D::Vector,
    rng: &mut SplitMix64,
) -> Result<Vec<D::Vector>, String> {
    let dmax = diam.iter().copied().fold(0.0, f64::max);
    let mut nc = [1usize; 3];
    for k in 0..D::DIM {
        nc[k] = ((l.get(k) / dmax).floor() as usize).max(1);
    }
    let ncell = nc[0] * nc[1] * nc[2];
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); ncell];
    let mut pos = vec![D::Vector::default(); diam.len()];
    let cell_of = |x: D::Vector| -> [usize; 3] {
        let mut c = [0usize; 3];
        for k in 0..D::DIM {
            c[k] = ((x.get(k) / l.get(k) * nc[k] as f64).floor() as usize).min(nc[k] - 1);
        }
        c
    };
    for i in 0..diam.len() {
        let mut placed = false;
        for _ in 0..100_000 {
            let mut x = D::Vector::default();
            for k in 0..D::DIM {
                x.set(k, rng.uniform() * l.get(k));
            }
            let c = cell_of(x);
            let mut ok = true;
            'search: for dz in 0..if D::DIM == 3 { 3 } else { 1 } {
                for dy in 0..3 {
                    for dx in 0..3 {
                        let off = [dx, dy, dz];
                        let mut cc = [0usize; 3];
                        for k in 0..3 {
                            cc[k] = if k < D::DIM {
                                (c[k] + nc[k] + off[k] - 1) % nc[k]
                            } else {
                                0
                            };
                        }
                        for &j in &cells[cc[0] + nc[0] * (cc[1] + nc[1] * cc[2])] {
                            let mut d = x - pos[j];
                            for k in 0..D::DIM {
                                let lk = l.get(k);
                                d.set(k, d.get(k) - lk * (d.get(k) / lk).round());
                            }
                            let r = 0.5 * (diam[i] + diam[j]);
                            if d.norm2() < r * r {
                                ok = false;
                                break 'search;
                            }
                        }
                    }
                }
            }
            if ok {
                pos[i] = x;
                cells[c[0] + nc[0] * (c[1] + nc[1] * c[2])].push(i);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!(
                "random sequential addition could not place grain {i} of {}",
                diam.len()
            ));
        }
    }
    Ok(pos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::RngCore;

    /// The generator this module carried before `rand_xoshiro` (kept here as
    /// the reference the packings were made with).
    struct Previous(u64);

    impl Previous {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
    }

    #[test]
    fn splitmix64_matches_the_reference_values() {
        // Vigna's splitmix64.c with state 1477776061723855037.
        let mut r = seeded(1_477_776_061_723_855_037);
        for want in [
            1_985_237_415_132_408_290u64,
            2_979_275_885_539_914_483,
            13_511_426_838_097_143_398,
            8_488_337_342_461_049_707,
            15_141_737_807_933_549_159,
        ] {
            assert_eq!(r.next_u64(), want);
        }
    }

    #[test]
    fn seeding_and_uniforms_are_those_of_the_previous_generator() {
        for seed in [0u64, 1, 7, 5 ^ 0x6772_6169_6e66_6c6f, u64::MAX] {
            let (mut a, mut b) = (seeded(seed), Previous(seed));
            for _ in 0..1000 {
                assert_eq!(a.next_u64(), b.next_u64());
            }
            let mut a = seeded(seed);
            let mut b = Previous(seed);
            for _ in 0..1000 {
                let want = (b.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
                assert_eq!(a.uniform().to_bits(), want.to_bits());
            }
        }
    }
}
