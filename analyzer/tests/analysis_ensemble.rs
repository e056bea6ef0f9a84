//! Streaming ensemble averages equal the two-pass offline computation
//! (issue 4, "Ensemble averaging, in one pass"; validation item 2).
//!
//! Relative differences: `T` and `⟨u⟩` per bin, `|Δ|/|ref|`; the kinetic
//! stress and both parts of `q_y`, the largest difference over bins and
//! components divided by the largest magnitude of the reference profile
//! (per-bin ratios are meaningless where a component crosses zero).
//! Tolerance 1e-9 throughout.

mod common;

use common::reference::TwoPass;
use common::{Owned, Random, Rng};
use grainflow_analyzer::cg::{Grid, Primary};
use grainflow_analyzer::stats::ensemble::{Ensemble, Fluctuation};
use grainflow_analyzer::stats::isa::Isa;
use grainflow_schemas::records::kind;
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord};

struct Scene {
    dim: u32,
    grains: usize,
    height: f64,
    mean_velocity: f64,
    shear_rate: f64,
    fluctuation: f64,
}

/// A sheared scene of `grains` free grains between plates 6 apart, in
/// dimension `dim`, moving at 0.3 plus 0.2 per unit height, with
/// fluctuations of 0.05.
fn sheared(dim: u32, grains: usize) -> Scene {
    Scene {
        dim,
        grains,
        height: 6.0,
        mean_velocity: 0.3,
        shear_rate: 0.2,
        fluctuation: 0.05,
    }
}

/// A small 3D scene sheared slowly, with small fluctuations.
const SMALL_SLOW_SHEAR: Scene = Scene {
    dim: 3,
    grains: 30,
    height: 5.0,
    mean_velocity: 0.0,
    shear_rate: 0.1,
    fluctuation: 0.1,
};

/// A random frame: plates at y < 0 and y > height, free grains in between,
/// velocities `(U + γ̇ y, 0, 0)` plus skewed fluctuations (so that `q_y` is
/// not zero), random contacts whose forces are correlated with the
/// velocities (so that the contact part of `q_y` is not zero either).
fn random_frame(scene: &Scene, index: u64, seed: u64) -> Owned {
    let mut rng = Rng::new(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03));
    let dim = scene.dim;
    let lx = 4.0;
    let rho = 6.0 / std::f64::consts::PI;
    let volume = |r: f64| {
        if dim == 3 {
            4.0 / 3.0 * std::f64::consts::PI * r * r * r
        } else {
            std::f64::consts::PI * r * r
        }
    };
    let mut grains = Vec::new();
    for (k, (y, kd)) in [
        (-0.5, kind::BOTTOM_PLATE),
        (scene.height + 0.5, kind::TOP_PLATE),
    ]
    .into_iter()
    .enumerate()
    {
        grains.push(GrainRecord {
            id: k as u32,
            kind: kd,
            radius: 0.5,
            mass: 1.0,
            position: [1.0, y, 0.0],
            ..Default::default()
        });
    }
    for k in 0..scene.grains {
        let r = 0.5 * (0.85 + 0.3 * rng.uniform());
        let y = r + (scene.height - 2.0 * r) * rng.uniform();
        let f = scene.fluctuation;
        // Skewed y fluctuation: exponential minus its mean.
        let e = -(1.0 - rng.uniform()).ln() - 1.0;
        let uy = f * e;
        let ux = scene.mean_velocity + scene.shear_rate * y + f * (rng.normal() + 0.5 * e);
        let uz = if dim == 3 { f * rng.normal() } else { 0.0 };
        grains.push(GrainRecord {
            id: 10 + k as u32,
            kind: kind::FREE,
            radius: r,
            mass: rho * volume(r),
            position: [
                lx * rng.uniform(),
                y,
                if dim == 3 { lx * rng.uniform() } else { 0.0 },
            ],
            velocity: [ux, uy, uz],
            // A mean spin −γ̇/2 about z (as in simple shear) plus a skewed
            // fluctuation, about every axis in 3D.
            angular_velocity: if dim == 3 {
                [
                    f * rng.normal(),
                    f * (rng.normal() + e),
                    -0.5 * scene.shear_rate + f * (rng.normal() + 0.5 * e),
                ]
            } else {
                [
                    0.0,
                    0.0,
                    -0.5 * scene.shear_rate + f * (rng.normal() + 0.5 * e),
                ]
            },
        });
    }
    let mut contacts = Vec::new();
    let n = grains.len();
    for _ in 0..2 * scene.grains {
        let a = 2 + (rng.next_u64() as usize % scene.grains);
        let b = if rng.uniform() < 0.15 {
            rng.next_u64() as usize % 2
        } else {
            2 + (rng.next_u64() as usize % scene.grains)
        };
        if a == b || b >= n {
            continue;
        }
        let (ga, gb) = (grains[a], grains[b]);
        let mut dir = [
            rng.normal(),
            rng.normal(),
            if dim == 3 { rng.normal() } else { 0.0 },
        ];
        let norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        dir.iter_mut().for_each(|x| *x /= norm);
        let scale = 1.0 / scene.fluctuation.max(1e-300);
        let mut force = [0.0; 3];
        for i in 0..3 {
            // Deviations of the velocities from the imposed profile, so that
            // forces stay O(1) when the mean velocity is huge.
            let dv = (ga.velocity[i]
                - gb.velocity[i]
                - if i == 0 {
                    scene.shear_rate * (ga.position[1] - gb.position[1])
                } else {
                    0.0
                })
                * scale;
            let dv = if gb.kind == kind::FREE {
                dv
            } else {
                ga.velocity[i] * 0.0 + rng.normal()
            };
            force[i] = -0.3 * dir[i] + 0.2 * dv + 0.1 * rng.normal();
        }
        if dim == 2 {
            force[2] = 0.0;
        }
        let branch_i = dir.map(|x| -x * ga.radius);
        let branch_j = dir.map(|x| x * gb.radius);
        contacts.push(ContactRecord {
            i: ga.id,
            j: gb.id,
            force,
            branch_i,
            branch_j,
            overlap: 1e-3,
            dissipation: rng.uniform(),
            ..Default::default()
        });
    }
    let header = FrameHeader {
        dim,
        frame_index: index,
        step: 10 * index,
        box_lengths: [lx, scene.height + 2.0, lx],
        ..Default::default()
    };
    Owned::new(header, grains, contacts)
}

#[derive(Debug, Default)]
struct Differences {
    velocity: f64,
    temperature: f64,
    kinetic_stress: f64,
    flux_kinetic: f64,
    flux_contact: f64,
    flux_spin: f64,
    spin: f64,
    contact_stress: f64,
    dissipation: f64,
    packing_fraction: f64,
    grain_density: f64,
}

fn max_norm_rel(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    if scale == 0.0 {
        diff
    } else {
        diff / scale
    }
}

fn compare(stream: &[Primary], reference: &[Primary]) -> Differences {
    assert_eq!(stream.len(), reference.len());
    let mut d = Differences::default();
    let collect = |p: &[Primary], f: &dyn Fn(&Primary) -> Vec<f64>| -> Vec<f64> {
        p.iter().flat_map(f).collect()
    };
    // A bin whose only grain sits where the profile is its own velocity
    // (frame fluctuations, a grain beyond the grid's end) has T = 0 up to
    // rounding (the reference's 1e-38, the one-pass expansion's 1e-18 of
    // the cancelling raw moments): where T is below 1e-9 of the largest,
    // the difference is taken relative to the largest T.
    let t_max = reference
        .iter()
        .filter_map(|r| r.granular_temperature)
        .fold(0.0, f64::max);
    for (s, r) in stream.iter().zip(reference) {
        assert_eq!(s.velocity.is_some(), r.velocity.is_some());
        if let (Some(us), Some(ur)) = (s.velocity, r.velocity) {
            for i in 0..3 {
                let scale = ur[i].abs().max(1e-300);
                if ur[i] != 0.0 {
                    d.velocity = d.velocity.max((us[i] - ur[i]).abs() / scale);
                }
            }
        }
        if let (Some(ts), Some(tr)) = (s.granular_temperature, r.granular_temperature) {
            assert!(tr >= 0.0 && t_max > 0.0);
            let scale = if tr > 1e-9 * t_max { tr } else { t_max };
            d.temperature = d.temperature.max((ts - tr).abs() / scale);
        }
        assert_eq!(s.grain_density.is_some(), r.grain_density.is_some());
        if let (Some(rs), Some(rr)) = (s.grain_density, r.grain_density) {
            assert!(rr > 0.0);
            d.grain_density = d.grain_density.max((rs - rr).abs() / rr);
        }
    }
    d.kinetic_stress = max_norm_rel(
        &collect(stream, &|p| p.kinetic_stress.to_vec()),
        &collect(reference, &|p| p.kinetic_stress.to_vec()),
    );
    d.contact_stress = max_norm_rel(
        &collect(stream, &|p| p.contact_stress.to_vec()),
        &collect(reference, &|p| p.contact_stress.to_vec()),
    );
    d.flux_kinetic = max_norm_rel(
        &collect(stream, &|p| vec![p.flux_kinetic]),
        &collect(reference, &|p| vec![p.flux_kinetic]),
    );
    d.flux_contact = max_norm_rel(
        &collect(stream, &|p| vec![p.flux_contact]),
        &collect(reference, &|p| vec![p.flux_contact]),
    );
    d.flux_spin = max_norm_rel(
        &collect(stream, &|p| vec![p.flux_spin]),
        &collect(reference, &|p| vec![p.flux_spin]),
    );
    d.spin = max_norm_rel(
        &collect(stream, &|p| p.spin.map_or(vec![], |w| w.to_vec())),
        &collect(reference, &|p| p.spin.map_or(vec![], |w| w.to_vec())),
    );
    d.dissipation = max_norm_rel(
        &collect(stream, &|p| vec![p.dissipation]),
        &collect(reference, &|p| vec![p.dissipation]),
    );
    d.packing_fraction = max_norm_rel(
        &collect(stream, &|p| vec![p.packing_fraction]),
        &collect(reference, &|p| vec![p.packing_fraction]),
    );
    d
}

/// The grid of a scene's first frame and that frame's largest radius.
fn grid_of(scene: &Scene, seed: u64) -> (Grid, f64) {
    grid_with_spacing(scene, seed, 0.5)
}

/// [`grid_of`] with bin spacing `spacing` (units of `d̄`).
fn grid_with_spacing(scene: &Scene, seed: u64, spacing: f64) -> (Grid, f64) {
    let first = random_frame(scene, 0, seed);
    let grid = Grid::from_frame(&first.frame(), spacing).unwrap();
    let rmax = first.grains.iter().map(|g| g.radius).fold(0.0, f64::max);
    (grid, rmax)
}

/// Two empty accumulators on the grid of a scene's first frame.
fn two_ensembles(scene: &Scene, seed: u64) -> (Ensemble, Ensemble) {
    let (grid, rmax) = grid_of(scene, seed);
    (Ensemble::new(grid.clone(), rmax), Ensemble::new(grid, rmax))
}

/// Runs the streaming accumulator over `frames` frames (every `transient`-th
/// frame offered as not accepted, which must change nothing) and the two-pass
/// reference over the accepted ones; returns the differences.
fn run(scene: &Scene, frames: u64, seed: u64, mode: Fluctuation, transient: u64) -> Differences {
    let (grid, rmax) = grid_of(scene, seed);
    run_on(grid, rmax, frames, mode, transient, |k| {
        random_frame(scene, k, seed)
    })
}

/// [`run`] on `grid` (free grains up to radius `rmax` in the first frame),
/// frame `k` being `frame(k)`.
fn run_on(
    grid: Grid,
    rmax: f64,
    frames: u64,
    mode: Fluctuation,
    transient: u64,
    frame: impl Fn(u64) -> Owned,
) -> Differences {
    let mut stream = Ensemble::new(grid.clone(), rmax);
    let mut reference = TwoPass::new(grid, mode);
    let accepted = |k: u64| transient == 0 || k % transient != 1;
    for k in 0..frames {
        let f = frame(k);
        stream.process(&f.frame(), accepted(k)).unwrap();
        if accepted(k) {
            reference.pass1(&f.frame());
        }
    }
    for k in (0..frames).filter(|&k| accepted(k)) {
        reference.pass2(&frame(k).frame());
    }
    let s = stream.primary(mode).unwrap();
    // The reference sees only the accepted frames.
    assert_eq!(
        stream.frames(),
        (0..frames).filter(|&k| accepted(k)).count() as u64
    );
    compare(&s, &reference.primary())
}

fn check(d: &Differences, what: &str) {
    eprintln!("{what}: {d:?}");
    let tol = 1e-9;
    for (name, x) in [
        ("velocity", d.velocity),
        ("temperature", d.temperature),
        ("kinetic_stress", d.kinetic_stress),
        ("flux_kinetic", d.flux_kinetic),
        ("flux_contact", d.flux_contact),
        ("flux_spin", d.flux_spin),
        ("spin", d.spin),
        ("contact_stress", d.contact_stress),
        ("dissipation", d.dissipation),
        ("packing_fraction", d.packing_fraction),
        ("grain_density", d.grain_density),
    ] {
        assert!(
            x <= tol,
            "{what}: {name} differs by {x:e} (tolerance {tol:e})"
        );
    }
}

#[test]
fn streaming_equals_two_pass_on_random_frames_3d_and_2d() {
    for dim in [3, 2] {
        let scene = sheared(dim, 80);
        for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
            let d = run(&scene, 300, 7 + dim as u64, mode, 5);
            check(&d, &format!("dim {dim} {mode:?}"));
        }
    }
}

#[test]
fn streaming_equals_two_pass_at_other_bin_spacings_and_beyond_the_grid() {
    // Bin spacings whose planes share a grid with the bins' (0.25, 0.3,
    // 0.45 and 1 d̄: the plane totals are summed on it) and one whose do not
    // (0.37 d̄: bin by bin), in 3D and 2D. From the second frame on, three
    // free grains lie beyond the grid's end bin centres (0.2 d̄ below the
    // first, 0.3 d̄ above the last, and 3 d̄ below the first, touching no
    // bin's plane), where the hat basis is clamped and the plane totals
    // take them bin by bin; and two 0.01 d̄ beyond the ends, less than half
    // a step of any of these grids, which the grid's points take.
    for (spacing, common) in [
        (0.25, true),
        (0.3, true),
        (0.45, true),
        (1.0, true),
        (0.37, false),
    ] {
        for dim in [3, 2] {
            let scene = sheared(dim, 60);
            let seed = 40 + dim as u64;
            let (grid, rmax) = grid_with_spacing(&scene, seed, spacing);
            assert_eq!(grid.common_planes().is_some(), common, "spacing {spacing}");
            let (first, last) = (grid.bin_centre(0), grid.bin_centre(grid.n_bins - 1));
            let d = grid.mean_diameter;
            for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
                let diff = run_on(grid.clone(), rmax, 120, mode, 0, |k| {
                    let mut f = random_frame(&scene, k, seed);
                    if k > 0 {
                        for (g, y) in [
                            first - 0.2 * d,
                            last + 0.3 * d,
                            first - 3.0 * d,
                            first - 0.01 * d,
                            last + 0.01 * d,
                        ]
                        .into_iter()
                        .enumerate()
                        {
                            f.grains[2 + g].position[1] = y;
                        }
                    }
                    f
                });
                check(&diff, &format!("spacing {spacing} dim {dim} {mode:?}"));
            }
        }
    }
}

#[test]
fn grains_at_the_rounding_edge_of_their_reach_weigh_in_every_bin_that_holds_their_slices() {
    // Review of the common grid: a grain meets the outermost plane of the
    // bin just beyond ⌊(d̄ + r)/s⌋ bins by rounding alone when (d̄ + r)/s is
    // a whole number computed a little below it (d̄ = 0.7, r = 0.35,
    // s = d̄/2: 3, computed 2.9999999999999996), with grains exactly at bin
    // centres; or when a grain one ulp below a bin centre is counted in the
    // interval above it (d̄ = 1, r = 0.4999999999999998, s = d̄/2). That
    // plane is a point of the common grid, shared by bins inside the
    // grain's window, so it holds the grain's slice, and the grain must
    // weigh in that bin too, or the bin's per-mass weights sum to less than
    // 1 (found: 24/25, and a bin velocity of 2.5102 against the
    // reference's 2.48). Streaming must equal two-pass.
    for (d, r, ulp_below) in [(0.7, 0.35, false), (1.0, 0.4999999999999998, true)] {
        let grid = Grid::new(3, d, 0.5 * d, 0.0, 10.0, 1.0, true).unwrap();
        assert!(grid.common_planes().is_some());
        let rho = 6.0 / std::f64::consts::PI;
        let frame = |k: u64| {
            let mut grains = Vec::new();
            for b in 1..grid.n_bins - 1 {
                // Every bin centre in even frames, every third in odd ones.
                if k % 2 == 1 && b % 3 != 0 {
                    continue;
                }
                let mut y = grid.bin_centre(b);
                if ulp_below && b == 9 {
                    y = f64::from_bits(y.to_bits() - 1);
                }
                let u = 1.0 + (b as f64 + 0.37 * k as f64).sin();
                grains.push(GrainRecord {
                    id: b as u32,
                    kind: kind::FREE,
                    radius: r,
                    mass: rho * 4.0 / 3.0 * std::f64::consts::PI * r * r * r,
                    position: [0.5, y, 0.5],
                    velocity: [u, 0.1 * u * u, 0.0],
                    angular_velocity: [0.0; 3],
                });
            }
            let header = FrameHeader {
                dim: 3,
                frame_index: k,
                step: 10 * k,
                box_lengths: [1.0, 12.0, 1.0],
                ..Default::default()
            };
            Owned::new(header, grains, Vec::new())
        };
        for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
            let diff = run_on(grid.clone(), r, 6, mode, 0, frame);
            check(&diff, &format!("d̄ {d} r {r} {mode:?}"));
        }
    }
}

#[test]
fn streaming_equals_two_pass_when_the_mean_is_a_million_times_the_fluctuation() {
    // 1e5 frames of 20 grains; mean velocity 1e6, fluctuation 1, shear 1e3
    // per unit height, so the mean profile dwarfs the fluctuations.
    let scene = Scene {
        dim: 3,
        grains: 20,
        height: 4.0,
        mean_velocity: 1e6,
        shear_rate: 1e3,
        fluctuation: 1.0,
    };
    let d = run(&scene, 100_000, 99, Fluctuation::Ensemble, 0);
    check(&d, "hard case");
}

#[test]
fn transient_frames_are_not_mixed_in() {
    // Frames offered with accept = false leave the totals unchanged.
    let scene = SMALL_SLOW_SHEAR;
    let (mut a, mut b) = two_ensembles(&scene, 3);
    for k in 0..50 {
        let f = random_frame(&scene, k, 3);
        a.process(&f.frame(), true).unwrap();
        b.process(&f.frame(), true).unwrap();
        let noise = random_frame(&scene, 1000 + k, 4);
        b.process(&noise.frame(), false).unwrap();
    }
    assert_eq!(
        a.primary(Fluctuation::Ensemble),
        b.primary(Fluctuation::Ensemble)
    );
    assert_eq!(a.primary(Fluctuation::Frame), b.primary(Fluctuation::Frame));
}

#[test]
fn simd_and_baseline_grain_passes_give_identical_bits() {
    // The AVX2 and AVX-512 builds of the grain passes perform the same IEEE
    // operations in the same order as the baseline build, so every field of
    // every frame profile and of the ensemble must be bit-identical (`==`
    // on f64, no tolerance). On a CPU without an instruction set its path
    // cannot be chosen: `set_isa` must then refuse it.
    for isa in [Isa::Avx2, Isa::Avx512] {
        for dim in [3, 2] {
            let scene = Scene {
                dim,
                grains: 400,
                height: 12.0,
                mean_velocity: 3.0,
                shear_rate: 0.2,
                fluctuation: 0.05,
            };
            let (mut base, mut simd) = two_ensembles(&scene, 21);
            assert!(base.set_isa(Isa::Baseline));
            if !simd.set_isa(isa) {
                assert!(!isa.supported());
                eprintln!("no {} on this CPU: its path cannot be chosen", isa.name());
                continue;
            }
            assert_eq!(simd.isa(), isa);
            for k in 0..40 {
                let f = random_frame(&scene, k, 21);
                let accept = k % 7 != 3;
                let a = base.process(&f.frame(), accept).unwrap().to_vec();
                let b = simd.process(&f.frame(), accept).unwrap().to_vec();
                assert_eq!(a, b, "{} dim {dim} frame {k}", isa.name());
            }
            for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
                assert_eq!(
                    base.primary(mode),
                    simd.primary(mode),
                    "{} dim {dim} {mode:?}",
                    isa.name()
                );
            }
        }
    }
}

#[test]
fn a_frame_with_no_grain_in_any_bin_adds_nothing() {
    // Regression: after a transient frame, an accepted frame whose free
    // grains all lie far outside the bins must not carry the transient
    // frame's moments into the totals. A (transient, empty, frames) and
    // B (empty, frames) must agree to rounding: their velocity shifts
    // differ (A's comes from the transient frame), which the contraction
    // removes exactly up to rounding; the transient frame's moments would be
    // one part in 18.
    let scene = SMALL_SLOW_SHEAR;
    let mut empty = random_frame(&scene, 1, 5);
    for g in empty.grains.iter_mut().filter(|g| g.kind == kind::FREE) {
        g.position[1] += 1000.0;
    }
    let (mut a, mut b) = two_ensembles(&scene, 5);
    a.process(&random_frame(&scene, 2, 5).frame(), false)
        .unwrap();
    a.process(&empty.frame(), true).unwrap();
    b.process(&empty.frame(), true).unwrap();
    for k in 3..20 {
        let f = random_frame(&scene, k, 5);
        a.process(&f.frame(), true).unwrap();
        b.process(&f.frame(), true).unwrap();
    }
    assert_eq!(a.frames(), 18);
    for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
        let (pa, pb) = (a.primary(mode).unwrap(), b.primary(mode).unwrap());
        check(&compare(&pa, &pb), &format!("{mode:?}"));
        for (x, y) in pa.iter().zip(&pb) {
            assert_eq!(x.packing_fraction, y.packing_fraction, "{mode:?}");
        }
    }
}
