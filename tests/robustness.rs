//! Robustness: conservation laws, periodic boundaries, determinism and hard
//! cases (stiff contacts, size ratio 3, grains starting exactly in contact,
//! fast grains, a 10^7-step run), plus three checks that hard cases exposed
//! (cell generation at low pressure, contacts dropped by a rebuild before
//! their opening step is booked, negative one-step dissipation). Every test
//! prints its figures (`cargo test --release --test robustness --
//! --nocapture`); no test asserts on wall-clock time.
//!
//! The energy ledger is `L = stored().total() + dissipated − external work`
//! (simulator/README.md, Integration); its drift `(L_end − L_start)/L_start` is the accuracy figure.
//!
//! Runtime: the 10^7-step run dominates (about 4 minutes on the 2-core
//! machine): `System::step` has a fixed cost of 15–25 µs whatever the grain
//! count (from 1 grain to 32), mostly kernel time, so fewer grains do not
//! make it faster. Generated cells are cached in
//! `$TMPDIR/grainflow-robustness-test-cells`.

mod common;

use common::{grain, open_box};
use grainflow_sim::isa::Isa;
use grainflow_sim::material::{DampingConvention, Material};
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::packing::{
    cell, contact_time_at_pressure, seeded, Cell, CellParams, SplitMix64, Uniform,
};
use grainflow_sim::setup::{Drive, GrainInit, Kind, Setup};
use grainflow_sim::system::System;
use grainflow_testkit::sim::sheared_setup;
use std::collections::HashSet;
use std::sync::OnceLock;
use std::time::Instant;

// ---------------------------------------------------------------- helpers

/// Storage index of grain `id`.
fn idx<D: Dim>(s: &System<D>, id: u32) -> usize {
    s.id.iter()
        .position(|&x| x == id)
        .expect("grain id present")
}

/// The energy ledger `stored + dissipated − external work`.
fn ledger<D: Dim>(s: &System<D>) -> f64 {
    s.stored().total() + s.cumulative.dissipated() - s.cumulative.external_work()
}

/// `Σ m |v|` over free grains (the momentum normalisation).
fn sum_m_abs_v<D: Dim>(s: &System<D>) -> f64 {
    (0..s.len())
        .filter(|&i| s.kind[i] == Kind::Free)
        .map(|i| s.mass[i] * s.vel[i].norm())
        .sum()
}

/// Largest component of `a − b`.
fn max_abs_diff<V: Vect>(a: V, b: V) -> f64 {
    (0..V::LEN)
        .map(|k| (a.get(k) - b.get(k)).abs())
        .fold(0.0, f64::max)
}

/// A box periodic on every axis, no walls, no plates, no gravity, default material.
fn periodic_box<D: Dim>(lengths: &[f64], dt: f64, grains: Vec<GrainInit<D>>) -> Setup<D> {
    Setup {
        material: Material::default(),
        dt,
        box_lengths: D::Vector::from_slice(lengths),
        periodic: [true; 3],
        walls: Vec::new(),
        grains,
        drive: Drive::default(),
        skin: 0.15,
    }
}

/// Minimum-image separation of two points in a box periodic on every axis.
fn min_image<D: Dim>(a: D::Vector, b: D::Vector, l: D::Vector) -> D::Vector {
    let mut d = a - b;
    for k in 0..D::DIM {
        let lk = l.get(k);
        d.set(k, d.get(k) - lk * (d.get(k) / lk).round());
    }
    d
}

/// Uniform in `[-a, a]`.
fn sym(rng: &mut SplitMix64, a: f64) -> f64 {
    a * (2.0 * rng.uniform() - 1.0)
}

/// Random vector with components uniform of standard deviation `sd`.
fn random_vec<V: Vect>(rng: &mut SplitMix64, sd: f64) -> V {
    let a = sd * 3f64.sqrt();
    let c = [sym(rng, a), sym(rng, a), sym(rng, a)];
    V::from_slice(&c)
}

/// Counts contact starts: call once per step with the system.
#[derive(Default)]
struct CollisionCounter {
    live: HashSet<(u32, u32)>,
    starts: u64,
}

impl CollisionCounter {
    fn update<D: Dim>(&mut self, s: &System<D>) {
        let mut now = HashSet::with_capacity(self.live.len() + 8);
        s.for_each_contact(|c| {
            let (a, b) = (s.id[c.i], s.id[c.j]);
            now.insert((a.min(b), a.max(b)));
        });
        self.starts += now.difference(&self.live).count() as u64;
        self.live = now;
    }
}

/// A granular gas of polydisperse grains (diameters uniform in [0.85, 1.15])
/// on a jittered lattice, fully periodic: FCC 4 × 4 × 5 cells (320 grains) at
/// packing fraction 0.47 in 3D, a triangular lattice 16 × 18 (288 disks) at
/// area fraction 0.65 in 2D. Each grain is displaced by up to `jitter` per
/// axis, a displacement being rejected when it would create an overlap.
/// Velocity and angular velocity components uniform with standard deviation
/// `sd_v` (net momentum not removed).
fn lattice_gas<D: Dim>(seed: u64, jitter: f64, sd_v: f64, dt: f64) -> Setup<D> {
    let mut rng = seeded(seed);
    let three = D::DIM == 3;
    let n = if three { 4 * 4 * 4 * 5 } else { 16 * 18 };
    let diam: Vec<f64> = (0..n).map(|_| 1.0 + sym(&mut rng, 0.15)).collect();
    let vol: f64 = diam.iter().map(|d| D::grain_volume(0.5 * d)).sum();
    let (mut sites, lengths): (Vec<[f64; 3]>, [f64; 3]) = if three {
        let (nx, ny, nz) = (4usize, 4usize, 5usize);
        let a = (vol / 0.47 / (nx * ny * nz) as f64).cbrt();
        let basis = [
            [0.0, 0.0, 0.0],
            [0.5, 0.5, 0.0],
            [0.5, 0.0, 0.5],
            [0.0, 0.5, 0.5],
        ];
        let mut s = Vec::new();
        for ix in 0..nx {
            for iy in 0..ny {
                for iz in 0..nz {
                    for b in &basis {
                        s.push([
                            (ix as f64 + b[0] + 0.25) * a,
                            (iy as f64 + b[1] + 0.25) * a,
                            (iz as f64 + b[2] + 0.25) * a,
                        ]);
                    }
                }
            }
        }
        (s, [nx as f64 * a, ny as f64 * a, nz as f64 * a])
    } else {
        let (nc, nr) = (16usize, 18usize);
        let b = (vol / 0.65 / (nc * nr) as f64 / (0.75f64).sqrt()).sqrt();
        let h = b * 0.75f64.sqrt();
        let mut s = Vec::new();
        for r in 0..nr {
            for c in 0..nc {
                s.push([
                    (c as f64 + 0.5 * (r % 2) as f64 + 0.25) * b,
                    (r as f64 + 0.5) * h,
                    0.0,
                ]);
            }
        }
        (s, [nc as f64 * b, nr as f64 * h, 1.0])
    };
    let l = D::Vector::from_slice(&lengths);
    let overlaps = |sites: &[[f64; 3]], i: usize, p: [f64; 3]| -> bool {
        (0..sites.len()).any(|j| {
            j != i && {
                let d = min_image::<D>(
                    D::Vector::from_slice(&p),
                    D::Vector::from_slice(&sites[j]),
                    l,
                );
                d.norm() < 0.5 * (diam[i] + diam[j])
            }
        })
    };
    for i in 0..n {
        assert!(
            !overlaps(&sites, i, sites[i]),
            "lattice site {i} overlaps before jitter"
        );
        for _ in 0..20 {
            let mut p = sites[i];
            for c in p.iter_mut().take(D::DIM) {
                *c += sym(&mut rng, jitter);
            }
            if !overlaps(&sites, i, p) {
                sites[i] = p;
                break;
            }
        }
    }
    let grains = (0..n)
        .map(|i| GrainInit {
            id: i as u32,
            kind: Kind::Free,
            diameter: diam[i],
            position: D::Vector::from_slice(&sites[i]),
            velocity: random_vec(&mut rng, sd_v),
            angular_velocity: random_vec(&mut rng, sd_v),
        })
        .collect();
    periodic_box::<D>(&lengths, dt, grains)
}

/// Shear-cell parameters: 3D, cross-section `cross × cross`, `free` free
/// grains, default material apart from the preparation friction `mu`.
fn cell_params(cross: f64, free: usize, seed: u64, pressure: f64, mu: f64) -> CellParams {
    let m = Material::default();
    CellParams {
        dim: 3,
        cross_section: vec![cross, cross],
        grains: free,
        polydispersity: 0.15,
        plate_thickness: 1.5,
        seed,
        pressure,
        effective_youngs_modulus: m.effective_youngs_modulus,
        density: m.density,
        friction: mu,
    }
}

/// Cache folder of this file's generated cells (reused across runs).
fn cache_dir() -> std::path::PathBuf {
    std::env::temp_dir().join("grainflow-robustness-test-cells")
}

/// The test cell of `seed` (6 × 6, 300 free grains, P = 1e-5, compressed
/// with friction `mu`), generated once per process and cached on disk.
fn cached_cell(slot: &'static OnceLock<Cell<D3>>, seed: u64, mu: f64) -> &'static Cell<D3> {
    slot.get_or_init(|| {
        let t = Instant::now();
        let p = cell_params(6.0, 300, seed, 1e-5, mu);
        let c = cell::<D3>(&p, Some(&cache_dir()), 1).expect("cell generation");
        let free = c.grains.iter().filter(|g| g.kind == Kind::Free).count();
        println!(
            "cell seed {seed}, μ = {mu}: {} grains ({free} free), box {:?}, ready in {:.2} s",
            c.grains.len(),
            c.box_lengths.to_vec(),
            t.elapsed().as_secs_f64()
        );
        c
    })
}

static CELL_SEED3: OnceLock<Cell<D3>> = OnceLock::new();
static CELL_SEED4: OnceLock<Cell<D3>> = OnceLock::new();
static CELL_SEED3_FRICTIONLESS: OnceLock<Cell<D3>> = OnceLock::new();

// ------------------------------------------------ 1. momentum conservation

/// Runs the lattice gas and returns (max relative momentum error, collisions).
fn momentum_run<D: Dim>(label: &str, dt: f64, steps: u64) -> (f64, u64) {
    let setup = lattice_gas::<D>(11, 0.05, 1e-3, dt);
    let mut s = System::new(&setup, 1).unwrap();
    let p0 = s.momentum();
    let norm = sum_m_abs_v(&s);
    let mut counter = CollisionCounter::default();
    counter.update(&s);
    let mut worst = 0.0f64;
    for _ in 0..steps {
        s.step().unwrap();
        counter.update(&s);
        worst = worst.max(max_abs_diff(s.momentum(), p0) / norm);
    }
    let p1 = s.momentum();
    println!(
        "{label}: {} grains, dt {dt}, {steps} steps, {} collisions ({:.2} per grain), {} rebuilds; \
         P0 = {:?}, P_end = {:?}, sum m|v| at t = 0: {norm:.4e} (at end {:.4e}); \
         max_t max_k |P_k(t) − P_k(0)| / sum m|v|(0) = {worst:.3e}",
        s.len(),
        counter.starts,
        counter.starts as f64 / s.len() as f64,
        s.rebuilds,
        p0.to_vec(),
        p1.to_vec(),
        sum_m_abs_v(&s),
    );
    (worst, counter.starts)
}

/// Pair forces are applied as `+F` on i and `−F` on j and the kicks are
/// linear, so momentum is conserved up to rounding: each step adds a relative
/// error of order 1e-16 of `Σ m|v|`, a random walk over 10^4 steps stays near
/// 1e-14; 1e-12 leaves a factor 100.
#[test]
fn momentum_is_conserved_in_a_periodic_gas_3d() {
    let (err, collisions) = momentum_run::<D3>("3D gas", 0.05, 20_000);
    assert!(collisions > 320, "too few collisions: {collisions}");
    assert!(err < 1e-12, "momentum error {err:e}");
}

#[test]
fn momentum_is_conserved_in_a_periodic_gas_2d() {
    let (err, collisions) = momentum_run::<D2>("2D gas", 0.05, 20_000);
    assert!(collisions > 288, "too few collisions: {collisions}");
    assert!(err < 1e-12, "momentum error {err:e}");
}

// ------------------------------------------ 2. periodic boundary straddle

/// Largest absolute disagreement of a per-grain quantity between two systems
/// (grains matched by id), and its largest magnitude in the first system.
fn disagreement<D: Dim, V: Vect>(
    a: &System<D>,
    b: &System<D>,
    get: impl Fn(&System<D>, usize) -> V,
) -> (f64, f64) {
    let scale = (0..a.len()).map(|i| get(a, i).norm()).fold(0.0, f64::max);
    let worst =
        a.id.iter()
            .enumerate()
            .map(|(i, &id)| max_abs_diff(get(a, i), get(b, idx(b, id))))
            .fold(0.0, f64::max);
    (worst, scale)
}

/// Relative differences (force, torque, velocity, angular velocity,
/// position) between the two systems. Each absolute difference is divided by
/// the peak magnitude of its quantity seen so far in `peak` (updated): the
/// force by max |F_i|, the torque by max r_i |F_i| (lever arm times force,
/// since the torque passes through zero), velocities by max |v_i|, spins by
/// max |ω_i|, positions (modulo the translation) by L.
fn compare_pair<D: Dim>(
    a: &System<D>,
    b: &System<D>,
    sv: D::Vector,
    lv: D::Vector,
    peak: &mut [f64; 4],
) -> [f64; 5] {
    let f = disagreement(a, b, |s, i| s.forces()[i]);
    let t = disagreement(a, b, |s, i| s.torques()[i]);
    let v = disagreement(a, b, |s, i| s.vel[i]);
    let w = disagreement(a, b, |s, i| s.omega[i]);
    let lever = (0..a.len())
        .map(|i| a.radius[i] * a.forces()[i].norm())
        .fold(0.0, f64::max);
    for (p, x) in peak.iter_mut().zip([f.1, lever, v.1, w.1]) {
        *p = p.max(x);
    }
    let rel = |d: f64, p: f64| if p > 0.0 { d / p } else { d };
    let mut x = 0.0f64;
    for (i, &id) in a.id.iter().enumerate() {
        let d = min_image::<D>(a.pos[i] + sv, b.pos[idx(b, id)], lv);
        x = x.max(d.norm() / lv.get(0));
    }
    [
        rel(f.0, peak[0]),
        rel(t.0, peak[1]),
        rel(v.0, peak[2]),
        rel(w.0, peak[3]),
        x,
    ]
}

/// Runs a pair in contact across the periodic boundaries and the same pair
/// translated by `shift` (wrapped into the box) side by side for 200 steps;
/// returns the worst relative differences.
fn straddle_case<D: Dim>(
    label: &str,
    l: f64,
    pair: [GrainInit<D>; 2],
    shift: [f64; 3],
    dt: f64,
) -> [f64; 5] {
    let lengths = [l, l, l];
    let lv = D::Vector::from_slice(&lengths);
    let sv = D::Vector::from_slice(&shift);
    let moved: Vec<GrainInit<D>> = pair
        .iter()
        .map(|g| {
            let mut g = *g;
            for k in 0..D::DIM {
                g.position
                    .set(k, (g.position.get(k) + sv.get(k)).rem_euclid(l));
            }
            g
        })
        .collect();
    // Sanity: the straddling pair overlaps only through the boundary.
    let direct = (pair[0].position - pair[1].position).norm();
    let image = min_image::<D>(pair[0].position, pair[1].position, lv).norm();
    let rs = 0.5 * (pair[0].diameter + pair[1].diameter);
    assert!(
        direct > 2.0 && image < rs,
        "{label}: direct {direct}, image {image}, r_i + r_j {rs}"
    );
    let mut a = System::new(&periodic_box::<D>(&lengths, dt, pair.to_vec()), 1).unwrap();
    let mut b = System::new(&periodic_box::<D>(&lengths, dt, moved), 1).unwrap();
    println!(
        "{label}: overlap {:.4e}, storage order straddle {:?} / interior {:?}",
        rs - image,
        a.id,
        b.id
    );
    let mut peak = [0.0f64; 4];
    let mut worst = compare_pair(&a, &b, sv, lv, &mut peak);
    println!(
        "  t = 0: relative differences force {:.2e}, torque {:.2e}",
        worst[0], worst[1]
    );
    let names = [
        "force",
        "torque",
        "velocity",
        "angular velocity",
        "position",
    ];
    for step in 1..=200u64 {
        a.step().unwrap();
        b.step().unwrap();
        let e = compare_pair(&a, &b, sv, lv, &mut peak);
        for k in 0..5 {
            worst[k] = worst[k].max(e[k]);
        }
        assert_eq!(
            a.contact_count(),
            b.contact_count(),
            "{label}: contact count at step {step}"
        );
        if step == 1 || step == 50 || step == 200 {
            let i0 = idx(&a, pair[0].id);
            println!(
                "  step {step}: contacts {}, |F_0| = {:.3e}, |T_0| = {:.3e}; relative differences: \
                 force {:.2e}, torque {:.2e}, velocity {:.2e}, angular velocity {:.2e}, position/L {:.2e}",
                a.contact_count(),
                a.forces()[i0].norm(),
                a.torques()[i0].norm(),
                e[0],
                e[1],
                e[2],
                e[3],
                e[4],
            );
            if step == 1 {
                assert_eq!(
                    a.contact_count(),
                    1,
                    "{label}: the pair must be in contact after one step"
                );
            }
        }
    }
    println!(
        "  worst over 200 steps: force {:.2e}, torque {:.2e}, velocity {:.2e}, angular velocity {:.2e}, position/L {:.2e}",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
    for (name, e) in names.iter().zip(worst) {
        assert!(e < 1e-12, "{label}: {name} differs by {e:e}");
    }
    worst
}

fn spinning<D: Dim>(id: u32, d: f64, pos: &[f64], vel: &[f64], w: &[f64]) -> GrainInit<D> {
    GrainInit {
        angular_velocity: D::AngVector::from_slice(w),
        ..grain::<D>(id, d, pos, vel)
    }
}

/// A contact across the x boundary, across the x and z boundaries (a box
/// corner) and, in 2D, across x, against the same pair in the interior
/// (overlap ~1e-2, sliding and spinning, dt = 0.02, 200 steps): forces,
/// torques, velocities and spins agree to 1e-12 relative to their peak
/// magnitudes and positions modulo the translation to 1e-12 L. The only
/// difference between the runs is rounding: positions of size L carry
/// ~1e-15 absolute error, which the overlap δ ~ 1e-2 amplifies to ~1e-13 in
/// the Hertz force; the storage order (which grain is i) also differs.
#[test]
fn contact_across_the_periodic_boundary_matches_the_interior() {
    let l = 8.0;
    let w_a = [1e-3, -2e-3, 3e-3];
    let w_b = [-2e-3, 1e-3, 5e-4];
    straddle_case::<D3>(
        "3D across x",
        l,
        [
            spinning::<D3>(7, 1.0, &[0.2, 4.0, 4.0], &[-1e-3, 2e-3, 0.0], &w_a),
            spinning::<D3>(3, 0.96, &[l - 0.7, 4.3, 3.8], &[1e-3, -1e-3, 5e-4], &w_b),
        ],
        [4.0, 0.0, 0.0],
        0.02,
    );
    straddle_case::<D3>(
        "3D across x and z (corner)",
        l,
        [
            spinning::<D3>(1, 1.1, &[0.1, 4.0, l - 0.2], &[-1e-3, 2e-3, 1e-3], &w_a),
            spinning::<D3>(2, 0.9, &[l - 0.8, 3.9, 0.2], &[1e-3, -1e-3, -5e-4], &w_b),
        ],
        [3.0, 1.5, 2.5],
        0.02,
    );
    straddle_case::<D2>(
        "2D across x",
        l,
        [
            spinning::<D2>(5, 1.0, &[0.2, 4.0], &[-1e-3, 2e-3], &[3e-3]),
            spinning::<D2>(4, 0.96, &[l - 0.7, 4.3], &[1e-3, -1e-3], &[-2e-3]),
        ],
        [4.0, 0.0, 0.0],
        0.02,
    );
}

// ------------------------------------------------------- 3. determinism

fn snapshot(s: &System<D3>) -> Vec<u64> {
    let mut out = Vec::with_capacity(s.len() * 10);
    for i in 0..s.len() {
        out.push(s.id[i] as u64);
        for v in [s.pos[i], s.vel[i], s.omega[i]] {
            out.extend(v.to_vec().into_iter().map(f64::to_bits));
        }
    }
    out
}

/// The same sheared cell (seed 3, 6 × 6 cross-section, 300 free grains,
/// P = 1e-5, μ_g = 0.15, dt = 0.2) run twice on 1 thread and once on 2
/// threads gives a bitwise identical state (positions, velocities, spins,
/// ledger, plate displacement) after 2000 steps, and so does every
/// instruction set of the pair pass this CPU runs (baseline, AVX2,
/// AVX-512; grainflow_sim::isa); seed 4 gives a different packing (no grain
/// with the same position and diameter).
#[test]
fn sheared_cell_is_bitwise_deterministic_for_any_thread_count() {
    let c = cached_cell(&CELL_SEED3, 3, 0.15);
    let setup = sheared_setup(c, 0.15);
    let run_isa = |threads: usize, isa: Option<Isa>| {
        let t = Instant::now();
        let mut s = System::new(&setup, threads).unwrap();
        if let Some(isa) = isa {
            assert!(s.set_isa(isa));
        }
        for _ in 0..2000 {
            s.step().unwrap();
        }
        println!(
            "  {threads} thread(s), {}: 2000 steps of {} grains in {:.2} s, {} contacts, {} rebuilds, ledger {:.6e}",
            s.isa().name(),
            s.len(),
            t.elapsed().as_secs_f64(),
            s.contact_count(),
            s.rebuilds,
            ledger(&s)
        );
        (
            snapshot(&s),
            ledger(&s).to_bits(),
            s.plates.top_displacement.to_bits(),
        )
    };
    let run = |threads: usize| run_isa(threads, None);
    let a = run(1);
    let b = run(1);
    let c2 = run(2);
    for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
        let r = run_isa(1, Some(isa));
        println!(
            "  {}: differing from the default: {}",
            isa.name(),
            differing_words(&a.0, &r.0)
        );
        assert!(a == r, "the {} pair pass differs", isa.name());
    }
    let differing = differing_words;
    println!(
        "determinism: {} words compared; differing 1t/1t: {}, 1t/2t: {}",
        a.0.len(),
        differing(&a.0, &b.0),
        differing(&a.0, &c2.0)
    );
    assert!(a == b, "two 1-thread runs differ");
    assert!(a == c2, "1-thread and 2-thread runs differ");

    let other = cached_cell(&CELL_SEED4, 4, 0.15);
    let same_free = c
        .grains
        .iter()
        .zip(&other.grains)
        .filter(|(p, q)| p.position == q.position && p.diameter == q.diameter)
        .count();
    println!(
        "seed 3 vs seed 4: {} vs {} grains, box y {:.4} vs {:.4}, identical grains {same_free}",
        c.grains.len(),
        other.grains.len(),
        c.box_lengths.get(1),
        other.box_lengths.get(1)
    );
    assert_eq!(
        same_free, 0,
        "a different seed must give a different packing"
    );
}

/// Words that differ between two snapshots.
fn differing_words(x: &[u64], y: &[u64]) -> usize {
    x.iter().zip(y).filter(|(p, q)| p != q).count()
}

// ------------------------------------------------------- 4. hard cases

/// 4a. Stiffness ratio E*/P = 1e7 (P = 1e-7, E* = 1), sheared at inertial
/// number 1e-2, dt = t_c/50 with t_c = `contact_time_at_pressure(3, 1e-7, 1,
/// 6/π)` = 30.5. `packing::cell` cannot prepare a cell at P = 1e-7 (see
/// `cell_generation_converges`), so the seed-3 cell prepared at 1e-5 is
/// decompressed by the servo first: 2000 steps of relaxation, then 4000
/// measured steps. The servo damping is 1 instead of 10: at this pressure the
/// packing is so soft that γ_sc = 10 relaxes the plate on a time scale of
/// ~10^4 (the pressure is still 12 P after 4000 steps).
///
/// Checks: every step Ok and the ledger finite; mean top-plate pressure over
/// the measured phase within a factor 2 of P; ledger drift over the measured
/// phase below 1e-3 of the energy that flowed through the ledger in that
/// phase (dissipation plus plate work), the second-order integration error
/// at 50 steps per contact time being ~1e-4.
#[test]
fn stiff_contacts_at_e_over_p_1e7() {
    let p = 1e-7;
    let c = cached_cell(&CELL_SEED3_FRICTIONLESS, 3, 0.0);
    let mut setup = sheared_setup(c, 0.15);
    let tc = contact_time_at_pressure(3, p, 1.0, 6.0 / std::f64::consts::PI);
    // sheared_setup targets P = 1e-5; rescale the drive to P = 1e-7 at the
    // same inertial number (U ∝ √P).
    setup.drive.pressure = p;
    setup.drive.bottom_velocity *= (p / 1e-5f64).sqrt();
    setup.drive.servo_damping = 1.0;
    setup.dt = tc / 50.0;
    let mut s = System::new(&setup, 2).unwrap();
    let cross = c.box_lengths.get(0) * c.box_lengths.get(2);
    let l0 = ledger(&s);
    let (relax, measure) = (2000u64, 4000u64);
    let (mut p_sum, mut p_min, mut p_max) = (0.0, f64::INFINITY, 0.0f64);
    let (mut l1, mut d1, mut w1, mut e1) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..relax + measure {
        if let Err(e) = s.step() {
            panic!("stiff cell: step {} failed: {e}", k + 1);
        }
        assert!(
            ledger(&s).is_finite(),
            "stiff cell: ledger at step {}",
            k + 1
        );
        let pt = s.plates.top_force.get(1) / cross;
        if (k + 1) % 500 == 0 {
            println!(
                "  step {}: top plate pressure {pt:.4e} ({:.3} P), gap {:.5}, kinetic {:.3e}, \
                 normal elastic {:.3e}, (L − L0)/L0 = {:.3e}",
                k + 1,
                pt / p,
                s.plate_gap(),
                s.stored().kinetic,
                s.stored().normal_elastic,
                (ledger(&s) - l0) / l0
            );
        }
        if k + 1 == relax {
            l1 = ledger(&s);
            d1 = s.cumulative.dissipated();
            w1 = s.cumulative.external_work();
            e1 = s.stored().total();
        }
        if k >= relax {
            p_sum += pt;
            p_min = p_min.min(pt);
            p_max = p_max.max(pt);
        }
    }
    let l2 = ledger(&s);
    let flow = (s.cumulative.dissipated() - d1).abs() + (s.cumulative.external_work() - w1).abs();
    let p_mean = p_sum / measure as f64;
    let drift_flow = (l2 - l1) / flow;
    println!(
        "stiff cell: E*/P = 1e7, t_c = {tc:.4}, dt = {:.4}, {} steps (t = {:.1}, strain {:.2e}), {} contacts; \
         relaxation: (L − L0)/L0 = {:.3e} (L0 = {l0:.4e}, the elastic energy at P = 1e-5); \
         measured phase: stored at start {e1:.4e}, dissipated {:.4e}, plate work {:.4e}, \
         ledger drift {:.3e} = {drift_flow:.3e} of the flow = {:.3e} of the stored energy; \
         top plate pressure mean {p_mean:.4e} = {:.3} P (min {:.3} P, max {:.3} P)",
        setup.dt,
        s.step,
        s.time,
        setup.drive.bottom_velocity * s.time / s.plate_gap(),
        s.contact_count(),
        (l1 - l0) / l0,
        s.cumulative.dissipated() - d1,
        s.cumulative.external_work() - w1,
        l2 - l1,
        (l2 - l1) / e1,
        p_mean / p,
        p_min / p,
        p_max / p,
    );
    assert!(
        p_mean > 0.5 * p && p_mean < 2.0 * p,
        "top plate pressure {p_mean:e} vs P = {p:e}"
    );
    assert!(
        drift_flow.abs() < 1e-3,
        "ledger drift {drift_flow:e} of the flow"
    );
}

/// One binary collision in an open box; returns (restitution of the normal
/// relative velocity, relative ledger error, relative momentum error).
fn binary<D: Dim>(
    label: &str,
    da: f64,
    db: f64,
    angle_deg: f64,
    v: f64,
    dt: f64,
) -> (f64, f64, f64) {
    let rs = 0.5 * (da + db);
    let th = angle_deg.to_radians();
    // b moves along −x towards a; the impact normal makes `angle` with x.
    let a = grain::<D>(0, da, &[10.0, 10.0, 10.0], &[0.0, 0.0, 0.0]);
    let pb = [
        10.0 + (rs + 1e-3) * th.cos(),
        10.0 + (rs + 1e-3) * th.sin(),
        10.0,
    ];
    let b = grain::<D>(1, db, &[pb[0] + 2e-3, pb[1], pb[2]], &[-v, 0.0, 0.0]);
    let setup = open_box::<D>(20.0, dt, DampingConvention::Paper, 0.7, vec![a, b]);
    let mut s = System::new(&setup, 1).unwrap();
    let l0 = ledger(&s);
    let p0 = s.momentum();
    let (ia, ib) = (idx(&s, 0), idx(&s, 1));
    let (mut touched, mut steps) = (false, 0u64);
    let mut n0 = D::Vector::default();
    let (mut min_diss, mut min_slip) = (f64::INFINITY, f64::INFINITY);
    let (mut min_step, mut first_step) = (0u64, 0u64);
    while steps < 10_000_000 {
        s.step().unwrap();
        steps += 1;
        let dd = s.last_step_dissipation();
        if dd.total() < min_diss {
            min_step = steps;
        }
        min_diss = min_diss.min(dd.total());
        min_slip = min_slip.min(dd.slip);
        let c = s.contact_count();
        if c > 0 && !touched {
            first_step = steps;
        }
        if c > 0 && !touched {
            touched = true;
            let d = s.pos[ib] - s.pos[ia];
            n0 = d * (1.0 / d.norm());
        }
        if touched && c == 0 {
            break;
        }
    }
    let l1 = ledger(&s);
    let dv0 = (D::Vector::from_slice(&[-v, 0.0, 0.0])).dot(n0);
    let dv1 = (s.vel[ib] - s.vel[ia]).dot(n0);
    let e = -dv1 / dv0;
    let dp = max_abs_diff(s.momentum(), p0) / sum_m_abs_v(&s).max(1e-300);
    let err = (l1 - l0) / l0;
    println!(
        "  {label}: d {da}/{db}, angle {angle_deg}°, v {v}, dt {dt}: {steps} steps, normal restitution {e:.5}, \
         ledger error {err:.3e} (dissipated {:.3e} of {l0:.3e}; slip {:.3e}), momentum error {dp:.2e}; \
         most negative one-step dissipation {min_diss:.3e} (slip part {min_slip:.3e}) at contact step {}",
        s.cumulative.dissipated(),
        s.cumulative.slip,
        min_step as i64 - first_step as i64 + 1,
    );
    (e, err, dp)
}

/// 4b. Size ratio 3 (diameters 0.5 and 1.5; mass ratio 27): head-on and
/// oblique impacts in an open box, small grain onto large and large onto
/// small, then a periodic bidisperse mixture.
///
/// Tolerances: the head-on restitution of this law depends on β only (simulator/README.md,
/// Normal damping), so it must be the paper value 0.7877 ± 0.002 as for equal grains
/// (collisions.rs); the ledger error of one collision is second order in dt
/// (simulator/README.md, Reference values: < 1e-5 of the impact energy at dt = 0.002 for d = 1); at dt = 0.01
/// with ~600 steps per contact we allow 1e-4.
#[test]
fn size_ratio_three_collisions_close_the_ledger() {
    let dt = 0.01;
    for (da, db) in [(1.5, 0.5), (0.5, 1.5)] {
        for angle in [0.0, 30.0, 60.0] {
            let (e, err, dp) = binary::<D3>("3D", da, db, angle, 1e-3, dt);
            if angle == 0.0 {
                assert!((e - 0.7877).abs() < 0.002, "head-on restitution {e}");
            }
            assert!(err.abs() < 1e-4, "ledger error {err:e}");
            assert!(dp < 1e-12, "momentum error {dp:e}");
        }
        let (e, err, _) = binary::<D2>("2D", da, db, 45.0, 1e-3, dt);
        assert!(
            err.abs() < 1e-4,
            "2D ledger error {err:e} (restitution {e})"
        );
    }

    // Periodic mixture: 30 grains of d = 1.5 and 100 of d = 0.5 in a 6^3
    // box (packing fraction 0.28), random sequential placement.
    let mut rng = seeded(5);
    let l = 6.0;
    let lv = <D3 as Dim>::Vector::from_slice(&[l, l, l]);
    let mut grains: Vec<GrainInit<D3>> = Vec::new();
    for id in 0..130u32 {
        let d = if id < 30 { 1.5 } else { 0.5 };
        loop {
            let p = [l * rng.uniform(), l * rng.uniform(), l * rng.uniform()];
            let pv = <D3 as Dim>::Vector::from_slice(&p);
            if grains
                .iter()
                .all(|g| min_image::<D3>(pv, g.position, lv).norm() > 0.5 * (d + g.diameter) + 0.01)
            {
                let v: [f64; 3] = [
                    sym(&mut rng, 2e-3),
                    sym(&mut rng, 2e-3),
                    sym(&mut rng, 2e-3),
                ];
                grains.push(grain::<D3>(id, d, &p, &v));
                break;
            }
        }
    }
    let dt = 0.05;
    let mut s = System::new(&periodic_box::<D3>(&[l, l, l], dt, grains), 1).unwrap();
    let l0 = ledger(&s);
    let p0 = s.momentum();
    let norm = sum_m_abs_v(&s);
    let mut counter = CollisionCounter::default();
    for _ in 0..10_000 {
        s.step().unwrap();
        counter.update(&s);
    }
    let err = (ledger(&s) - l0) / l0;
    let dp = max_abs_diff(s.momentum(), p0) / norm;
    println!(
        "periodic mixture: 130 grains, dt {dt}, 10000 steps, {} collisions; kinetic {:.3e} -> {:.3e}, \
         dissipated {:.3e}; ledger drift {err:.3e}; momentum error {dp:.2e}",
        counter.starts,
        l0,
        s.stored().kinetic,
        s.cumulative.dissipated()
    );
    assert!(counter.starts > 100);
    // Each collision contributes a second-order error of order 1e-6 of its
    // energy at ~600 steps per contact (above), (600/100)^2 more at the ~100
    // steps per small–small contact here: ~4e-5; allow 1e-4.
    assert!(err.abs() < 1e-4, "mixture ledger drift {err:e}");
    assert!(dp < 1e-12, "mixture momentum error {dp:e}");
}

/// Finds a placement of grain b at nominal distance `r_a + r_b` from grain a
/// (direction in the x–y plane) for which the simulator's own arithmetic
/// (`d² = 0 + dx² + dy² + dz²`) gives `d² < (r_a + r_b)²` while
/// `sqrt(d²) == r_a + r_b`: a listed contact with overlap exactly 0.
fn degenerate_touching_position(xa: [f64; 3], rs: f64) -> [f64; 3] {
    for k in 0..100_000 {
        let th = 0.3 + 1e-4 * k as f64;
        let xb = [xa[0] + rs * th.cos(), xa[1] + rs * th.sin(), xa[2]];
        let dx = [xa[0] - xb[0], xa[1] - xb[1], xa[2] - xb[2]];
        let d2 = 0.0 + dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
        if d2 < rs * rs && d2.sqrt() == rs {
            return xb;
        }
    }
    panic!("no degenerate placement found");
}

/// 4c. Grains starting exactly in contact, centre distance r_a + r_b:
/// along x with exactly representable numbers (d = 1 and 0.875 at x = 10
/// and 10.9375: `d² == (r_a + r_b)²`, no contact), along x with d = 1 and
/// 0.9 at 10 and 10.95 (rounded: overlap ~1e-15), and obliquely (the
/// nearest representable placement for which the simulator computes
/// `d² < (r_a + r_b)²` but `sqrt(d²) == r_a + r_b`, an overlap of exactly 0);
/// at rest or approaching at 1e-3 with a tangential component and a spin.
/// Every step Ok and the ledger finite at t = 0 and at every step; at rest
/// nothing moves; when approaching, the first force on b pushes it away
/// from a (F_b·n_ab > 0) and the ledger closes to 1e-4 of the initial
/// energy after the collision (as in 4b).
#[test]
fn grains_starting_exactly_in_contact() {
    let dt = 0.01;
    let xa = [10.0, 10.0, 10.0];
    let exact = [10.9375, 10.0, 10.0];
    let dx = xa[0] - exact[0];
    assert!(
        0.0 + dx * dx == 0.9375f64 * 0.9375,
        "the exact placement is exact"
    );
    let rounded = [xa[0] + 0.95, 10.0, 10.0];
    let oblique = degenerate_touching_position(xa, 0.95);
    let d = [oblique[0] - xa[0], oblique[1] - xa[1], 0.0];
    println!(
        "oblique placement: b at {oblique:?}, computed d² = {:.17e} < (r_a + r_b)² = {:.17e}, \
         sqrt(d²) = r_a + r_b = 0.95",
        0.0 + d[0] * d[0] + d[1] * d[1],
        0.95f64 * 0.95
    );
    let placements = [
        ("axis exact", 0.875, exact),
        ("axis rounded", 0.9, rounded),
        ("oblique", 0.9, oblique),
    ];
    let da = 1.0;
    let mut failures = Vec::new();
    for (place, db, xb) in placements {
        let dir = {
            let v = [xb[0] - xa[0], xb[1] - xa[1], xb[2] - xa[2]];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / n, v[1] / n, v[2] / n]
        };
        for speed in [0.0, 1e-3] {
            // b approaches a along the line of centres, with a tangential
            // component and a spin so that the Mindlin spring is loaded.
            let vb = [
                -speed * dir[0] + 0.3 * speed * dir[1],
                -speed * dir[1] - 0.3 * speed * dir[0],
                0.0,
            ];
            let a = grain::<D3>(0, da, &xa, &[0.0, 0.0, 0.0]);
            let b = GrainInit {
                angular_velocity: <D3 as Dim>::AngVector::from_slice(&[0.0, 0.0, speed]),
                ..grain::<D3>(1, db, &xb, &vb)
            };
            let label = format!("{place}, approach speed {speed}");
            let mut s = System::new(
                &open_box::<D3>(20.0, dt, DampingConvention::Paper, 0.7, vec![a, b]),
                1,
            )
            .unwrap();
            let st0 = s.stored();
            println!(
                "  {label}: at t = 0 stored {st0:?}, contacts {}",
                s.contact_count()
            );
            if !st0.total().is_finite() {
                failures.push(format!(
                    "{label}: non-finite stored energy at t = 0: {st0:?}"
                ));
            }
            // The ledger reference (without the non-finite part if any).
            let l0 = if st0.total().is_finite() {
                st0.total()
            } else {
                st0.kinetic + st0.rotational + st0.normal_elastic
            };
            let mut first_force = None;
            let mut first_bad = None;
            for k in 0..3000u64 {
                if let Err(e) = s.step() {
                    failures.push(format!("{label}: step {} returned an error: {e}", k + 1));
                    break;
                }
                let ib = idx(&s, 1);
                if first_force.is_none() && s.forces()[ib].norm() > 0.0 {
                    first_force = Some((k + 1, s.forces()[ib]));
                }
                let l = ledger(&s);
                if first_bad.is_none()
                    && !(l.is_finite() && s.pos[ib].is_finite() && s.vel[ib].is_finite())
                {
                    first_bad = Some(k + 1);
                    failures.push(format!(
                        "{label}: non-finite ledger {l} at step {} (stored {:?})",
                        k + 1,
                        s.stored()
                    ));
                }
            }
            if let Some(k) = first_bad {
                println!("  {label}: FAILED: non-finite ledger from step {k} on");
            }
            let (ia, ib) = (idx(&s, 0), idx(&s, 1));
            if speed == 0.0 {
                // Nothing may happen: no force, no motion.
                let moved = (s.pos[ib] - <D3 as Dim>::Vector::from_slice(&xb)).norm();
                println!(
                    "  {label}: after 3000 steps |F_b| = {:e}, b moved {moved:e}, ledger {:e}",
                    s.forces()[ib].norm(),
                    ledger(&s)
                );
                if moved > 1e-12 || s.forces()[ib].norm() > 1e-12 {
                    failures.push(format!("{label}: resting grains moved by {moved:e}"));
                }
            } else {
                let (k1, f1) = first_force.expect("the approaching pair must collide");
                let n_ab = <D3 as Dim>::Vector::from_slice(&dir);
                let err = (s.stored().total() + s.cumulative.dissipated() - l0) / l0;
                let e = (s.vel[ib] - s.vel[ia]).dot(n_ab) / speed;
                println!(
                    "  {label}: first force on b at step {k1}: {:?} (F·n_ab = {:.3e} > 0 pushes b away), \
                     normal restitution {e:.5}, ledger error {err:.3e}, contacts at end {}",
                    f1.to_vec(),
                    f1.dot(n_ab),
                    s.contact_count()
                );
                if f1.dot(n_ab) <= 0.0 {
                    failures.push(format!("{label}: first force on b points towards a"));
                }
                if err.is_nan() || err.abs() >= 1e-4 || s.contact_count() != 0 {
                    failures.push(format!(
                        "{label}: ledger error {err:e}, contacts {}",
                        s.contact_count()
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "failures:\n{}", failures.join("\n"));
}

/// 4d. Fast grains across the periodic boundary.
///
/// (i) Galilean boost: a pair moving together at 0.5 along x (relative
/// approach 0.01, oblique, spinning) in a periodic box of length 6 at
/// dt = 0.28, i.e. 0.14 per step against a skin of 0.15: the list is rebuilt
/// on every step, the pair crosses the boundary dozens of times, collides
/// while straddling it, and its relative motion, spins and dissipation agree
/// with the same collision in the rest frame to 1e-9 (rounding of positions
/// of size L; the boost is exact otherwise); momentum conserved to 1e-12.
///
/// (ii) A grain at 0.5 hitting a resting grain across the boundary
/// (dt = 0.02, ~160 steps per contact): ledger closes to 1e-4 of the impact
/// energy, momentum to 1e-12.
#[test]
fn fast_grains_across_the_periodic_boundary() {
    let l = 6.0;
    let dt = 0.28;
    let boost = 0.5;
    let make = |u: f64| {
        // Contact starts at t ≈ 0.5/0.01 = 50 when a's front is near x = L.
        let a = spinning::<D3>(
            0,
            1.0,
            &[2.45, 3.0, 3.0],
            &[u + 0.005, 0.0, 0.0],
            &[0.0, 0.0, 2e-3],
        );
        let b = spinning::<D3>(
            1,
            0.9,
            &[2.45 + 0.95 + 0.5, 3.25, 3.0],
            &[u - 0.005, 0.0, 0.0],
            &[0.0, 1e-3, 0.0],
        );
        periodic_box::<D3>(&[l, l, l], dt, vec![a, b])
    };
    let mut s = System::new(&make(boost), 1).unwrap();
    let mut r = System::new(&make(0.0), 1).unwrap();
    let r_l0 = ledger(&r);
    let s_l0 = ledger(&s);
    let p0 = s.momentum();
    let norm = sum_m_abs_v(&s);
    let (mut steps_in_contact, mut straddling_contact_steps) = (0u64, 0u64);
    let steps = 1500u64;
    let mut worst_rel_v = 0.0f64;
    for _ in 0..steps {
        s.step().unwrap();
        r.step().unwrap();
        let (ia, ib) = (idx(&s, 0), idx(&s, 1));
        if s.contact_count() > 0 {
            steps_in_contact += 1;
            // Straddling: the centres are on either side of the x boundary.
            if (s.pos[ia].get(0) - s.pos[ib].get(0)).abs() > 0.5 * l {
                straddling_contact_steps += 1;
            }
        }
        let (ja, jb) = (idx(&r, 0), idx(&r, 1));
        let rel_s = s.vel[ia] - s.vel[ib];
        let rel_r = r.vel[ja] - r.vel[jb];
        worst_rel_v = worst_rel_v.max(max_abs_diff(rel_s, rel_r) / 0.01);
        assert_eq!(s.contact_count(), r.contact_count());
    }
    let (ia, ja) = (idx(&s, 0), idx(&r, 0));
    let crossings = ((s.unwrapped_position(ia).get(0) - s.pos[ia].get(0)) / l).round();
    let dw = max_abs_diff(s.omega[ia], r.omega[ja]) / r.omega[ja].norm();
    let diss_s = s.cumulative.dissipated();
    let diss_r = r.cumulative.dissipated();
    let dp = max_abs_diff(s.momentum(), p0) / norm;
    let e_rel = 0.5 * (s.mass[0] * s.mass[1] / (s.mass[0] + s.mass[1])) * 0.01f64.powi(2);
    let err_r = (ledger(&r) - r_l0) / e_rel;
    println!(
        "boosted pair: dt {dt}, speed {boost} ({:.3} per step, skin 0.15), {steps} steps, {} rebuilds, \
         grain a crossed the x boundary {crossings} times; {steps_in_contact} steps in contact, \
         {straddling_contact_steps} of them straddling the boundary; relative velocity boosted vs rest frame \
         {worst_rel_v:.2e} (of 0.01), spin {dw:.2e}; dissipated {diss_s:.6e} vs {diss_r:.6e} (rel {:.2e}); \
         momentum error {dp:.2e}; rest-frame ledger error / impact energy {err_r:.3e}",
        boost * dt,
        s.rebuilds,
        (diss_s - diss_r).abs() / diss_r,
    );
    assert!(s.rebuilds >= steps, "the list must be rebuilt every step");
    assert!(crossings >= 30.0);
    assert!(steps_in_contact > 10 && straddling_contact_steps > 0);
    assert!(worst_rel_v < 1e-9 && dw < 1e-9 && (diss_s - diss_r).abs() < 1e-9 * diss_r);
    assert!(dp < 1e-12);
    // ~25 steps per contact: second-order error ~(700/25)^2 × 1e-6 (4b at
    // ~700 steps per contact) ≈ 1e-3 of the impact energy; allow 5e-3.
    assert!(err_r.abs() < 5e-3, "rest-frame ledger error {err_r:e}");
    let err_s = (ledger(&s) - s_l0) / e_rel;
    println!("  boosted-frame ledger error / impact energy {err_s:.3e}");
    assert!(
        (err_s - err_r).abs() < 1e-6,
        "boosted ledger {err_s:e} vs rest frame {err_r:e}"
    );

    // (ii) fast impact across the boundary.
    let dt = 0.02;
    let a = spinning::<D3>(
        0,
        1.0,
        &[l - 2.0, 3.0, 3.0],
        &[boost, 0.0, 0.0],
        &[0.0, 0.0, 0.0],
    );
    let b = spinning::<D3>(1, 1.0, &[0.3, 3.2, 3.0], &[0.0, 0.0, 0.0], &[0.0, 0.0, 0.0]);
    let mut s = System::new(&periodic_box::<D3>(&[l, l, l], dt, vec![a, b]), 1).unwrap();
    let l0 = ledger(&s);
    let p0 = s.momentum();
    let norm = sum_m_abs_v(&s);
    let mut counter = CollisionCounter::default();
    let mut max_overlap = 0.0f64;
    for _ in 0..400 {
        s.step().unwrap();
        counter.update(&s);
        s.for_each_contact(|c| max_overlap = max_overlap.max(c.overlap));
    }
    let err = (ledger(&s) - l0) / l0;
    let dp = max_abs_diff(s.momentum(), p0) / norm;
    println!(
        "fast impact: speed {boost}, dt {dt}, {} contact(s), max overlap {max_overlap:.3}, contacts at end {}, \
         dissipated {:.3e} of {l0:.3e}; ledger error {err:.3e}, momentum error {dp:.2e}; velocities a {:?} b {:?}",
        counter.starts,
        s.contact_count(),
        s.cumulative.dissipated(),
        s.vel[idx(&s, 0)].to_vec(),
        s.vel[idx(&s, 1)].to_vec()
    );
    assert_eq!(counter.starts, 1);
    assert_eq!(s.contact_count(), 0);
    assert!(err.abs() < 1e-4, "fast impact ledger error {err:e}");
    assert!(dp < 1e-12);
}

/// 4d (iii). A pair separating faster than the skin per step: two d = 1
/// grains at ±0.5 (relative speed 1, oblique) in an open box at dt = 0.28,
/// i.e. t_c/10.2 for the Hertz contact time at this speed (admissible by the
/// t_c/10 guard of `check`). With the default skin (0.15) the pair moves
/// apart by 0.22 in the step on which the contact opens, so the rebuild on
/// that step no longer lists it; with skin 3 it stays listed. The
/// trajectories are bitwise identical (open box: rebuilds do not move
/// grains), so the booked dissipation must be identical too (to 1e-12
/// relative): the list is an implementation detail of the ledger.
#[test]
fn fast_separation_books_the_opening_step_whatever_the_skin() {
    let dt = 0.28;
    let run = |skin: f64| {
        let a = grain::<D3>(0, 1.0, &[8.0, 10.0, 10.0], &[0.5, 0.0, 0.0]);
        let b = grain::<D3>(1, 1.0, &[9.5, 10.3, 10.0], &[-0.5, 0.0, 0.0]);
        let mut setup = open_box::<D3>(20.0, dt, DampingConvention::Paper, 0.7, vec![a, b]);
        setup.skin = skin;
        let mut s = System::new(&setup, 1).unwrap();
        let l0 = ledger(&s);
        let mut contact_steps = 0;
        for _ in 0..100 {
            s.step().unwrap();
            contact_steps += s.contact_count();
        }
        let state: Vec<u64> = (0..2)
            .flat_map(|i| [s.pos[i], s.vel[i], s.omega[i]])
            .flat_map(|v| v.to_vec())
            .map(f64::to_bits)
            .collect();
        println!(
            "  skin {skin}: {contact_steps} steps in contact, {} rebuilds, dashpot {:.6e}, slip {:.6e}, \
             stiffness {:.6e}, ledger error / impact energy {:.3e}",
            s.rebuilds,
            s.cumulative.dashpot,
            s.cumulative.slip,
            s.cumulative.stiffness,
            (ledger(&s) - l0) / l0
        );
        (state, s.cumulative)
    };
    let (state_a, ca) = run(0.15);
    let (state_b, cb) = run(3.0);
    assert!(state_a == state_b, "the skin changed the trajectory");
    let rel = (ca.dissipated() - cb.dissipated()).abs() / cb.dissipated();
    println!(
        "fast separation: dissipation with skin 0.15 {:.6e}, with skin 3 {:.6e} (relative difference {rel:.3e})",
        ca.dissipated(),
        cb.dissipated()
    );
    assert!(rel < 1e-12, "dissipation depends on the skin: {rel:e}");
}

/// One oblique impact of two d = 1 spheres (simulator/README.md, Contact law reference case:
/// relative speed 0.01 at `angle` from the normal, default material, paper
/// damping); returns (most negative one-step dissipation / impact energy,
/// its contact step, its parts, the collision's total dissipation / impact energy).
fn one_step_dissipation(angle_deg: f64, dt: f64) -> (f64, u64, [f64; 3], f64) {
    let th = angle_deg.to_radians();
    let v = 0.01;
    let a = grain::<D3>(
        0,
        1.0,
        &[10.0, 10.0, 10.0],
        &[0.5 * v * th.cos(), 0.5 * v * th.sin(), 0.0],
    );
    let b = grain::<D3>(
        1,
        1.0,
        &[11.0 + 1e-9, 10.0, 10.0],
        &[-0.5 * v * th.cos(), -0.5 * v * th.sin(), 0.0],
    );
    let mut s = System::new(
        &open_box::<D3>(20.0, dt, DampingConvention::Paper, 0.7, vec![a, b]),
        1,
    )
    .unwrap();
    let e_imp = s.stored().kinetic;
    let (mut worst, mut at, mut parts) = (f64::INFINITY, 0u64, [0.0; 3]);
    let mut k = 0u64;
    let mut touched = false;
    let mut total = 0.0;
    for _ in 0..1_000_000 {
        s.step().unwrap();
        total += s.last_step_dissipation().total();
        if s.contact_count() > 0 {
            touched = true;
            k += 1;
        } else if touched {
            break;
        }
        let d = s.last_step_dissipation();
        if d.total() < worst {
            worst = d.total();
            at = k;
            parts = [d.dashpot, d.slip, d.stiffness];
        }
    }
    (worst / e_imp, at, parts, total / e_imp)
}

/// simulator/README.md, Contact law states `χ_c = χ_dash + χ_slip + χ_stiff ≥ 0`, but its sliding
/// rule ("the spring holds exactly the friction force", `F_te = F_t`) makes a
/// sliding step store more spring energy than the step's work when the
/// dashpot dominates the trial force (first touch, stick→slip switches), so
/// single steps book a small negative slip term. The ledger still closes
/// (`tests/ledger.rs`). This test measures the most negative one-step value
/// in oblique impacts at 30°, 45° and 60° (dt = 0.002) and bounds it at 1e-3
/// of the impact energy (measured: about −3.7e-4 at 30°), so that a change of
/// the booking that makes it worse is caught; the dissipation summed over the
/// whole collision is positive.
#[test]
fn one_step_dissipation_is_bounded_below_and_the_collision_total_is_positive() {
    for angle in [30.0, 45.0, 60.0] {
        let (w, at, parts, total) = one_step_dissipation(angle, 0.002);
        println!(
            "oblique impact {angle}°: smallest one-step dissipation {w:.3e} of the impact energy at contact step {at} \
             (dashpot {:.3e}, slip {:.3e}, stiffness {:.3e}); collision total {total:.4}",
            parts[0], parts[1], parts[2]
        );
        assert!(
            w > -1e-3,
            "{angle}°: one-step dissipation {w:e} of the impact energy"
        );
        assert!(total > 0.0, "{angle}°: collision dissipation {total}");
    }
}

/// `packing::cell` must prepare a cell for every seed and for every
/// pressure of the hard cases. Small cells (3D, 4 × 4 cross-section, 60
/// free grains, 167 grains in all): the frictionless preparation of seed 4
/// at P = 1e-5 is the control (converges in ~1 s); the preparation with the
/// scene's friction μ_g = 0.15 of the same seed (it did not converge before
/// commit 523224d) and the frictionless one at P = 1e-7 (seed 3,
/// E*/P = 1e7) must converge as well. The two run in parallel (each gives
/// up after 10^6 steps, ~60 s).
#[test]
fn cell_generation_converges() {
    let run = |label: &str, seed: u64, p: f64, mu: f64| {
        let t = Instant::now();
        let r = cell::<D3>(&cell_params(4.0, 60, seed, p, mu), None, 1);
        let line = format!(
            "{label} (seed {seed}, P = {p:e}, μ = {mu}): {} in {:.1} s",
            match &r {
                Ok(c) => format!(
                    "Ok, {} grains, L_y = {:.4}",
                    c.grains.len(),
                    c.box_lengths.get(1)
                ),
                Err(e) => format!("Err({e})"),
            },
            t.elapsed().as_secs_f64()
        );
        println!("{line}");
        (r.is_ok(), line)
    };
    let control = run("control", 4, 1e-5, 0.0);
    assert!(control.0, "the control must converge: {}", control.1);
    let (frictional, stiff) = std::thread::scope(|sc| {
        let a = sc.spawn(|| run("frictional preparation", 4, 1e-5, 0.15));
        let b = sc.spawn(|| run("low pressure", 3, 1e-7, 0.0));
        (a.join().unwrap(), b.join().unwrap())
    });
    let failed: Vec<String> = [frictional, stiff]
        .into_iter()
        .filter(|r| !r.0)
        .map(|r| r.1)
        .collect();
    assert!(
        failed.is_empty(),
        "cell generation failed:\n{}",
        failed.join("\n")
    );
}

/// 4e. 10^7 steps of the SI settling scene with 32 grains (two layers
/// settling onto the floor of a 5 × 5 periodic cross-section, g = 1e-7,
/// dt = 0.2; t = 2e6, 40 times the SI's 5e4). The drift is normalised as in
/// the SI by the initial total energy with the floor at y = 0. Tolerances:
/// |drift| < 1e-3 (tests/ledger.rs requires this of the 200-grain settling at
/// dt = 0.2; the SI reports 5e-3); once the grains are at rest (t ≫ 1e4) the
/// ledger must not move, so the drift over the second half of the run must
/// stay below 1e-5. The wall time is measured and printed, not asserted.
#[test]
#[ignore = "slow group: cargo test --release --workspace -- --ignored"]
fn ten_million_steps_stay_bounded() {
    let n = 32;
    let setup = grainflow_sim::scenarios::settling::<D3>(n, 0.2, 9);
    let mut s = System::new(&setup, 1).unwrap();
    let l0 = ledger(&s);
    let total = 10_000_000u64;
    let t = Instant::now();
    let mut at_half = 0.0;
    let mut worst = 0.0f64;
    for k in 0..total {
        if let Err(e) = s.step() {
            panic!("long run: step {} failed: {e}", k + 1);
        }
        if k % 100_000 == 99_999 {
            let d = (ledger(&s) - l0) / l0;
            assert!(d.is_finite());
            worst = worst.max(d.abs());
            if k + 1 == total / 2 {
                at_half = d;
            }
        }
    }
    let el = t.elapsed().as_secs_f64();
    let drift = (ledger(&s) - l0) / l0;
    println!(
        "long run: {n} grains, {total} steps (t = {:.3e}) in {el:.1} s ({:.3e} steps/s, {:.2} µs/step), {} rebuilds, {} contacts; \
         ledger L0 = {l0:.4e}; drift at half {at_half:.3e}, at end {drift:.3e}, max |drift| {worst:.3e}; \
         kinetic at end {:.3e}",
        s.time,
        total as f64 / el,
        el / total as f64 * 1e6,
        s.rebuilds,
        s.contact_count(),
        s.stored().kinetic
    );
    assert!(drift.abs() < 1e-3, "long-run drift {drift:e}");
    assert!(
        (drift - at_half).abs() < 1e-5,
        "drift still moving: {at_half:e} -> {drift:e}"
    );
}
