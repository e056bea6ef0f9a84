//! Physics checks of the coarse-graining on hand-built frames with known
//! answers (analyzer/README.md, Coarse-graining "Checks that must hold"; issue 4 validation item 1), in
//! 2D and 3D.
//!
//! The lattice: grains of radius ½ on a simple cubic (square in 2D) lattice of
//! spacing 1, layers at `y = ½ + k`, a rough plate layer below and above;
//! velocities `(γ̇ y + s c, 0, s c)` with a checkerboard sign `s`, so the mean
//! profile is exactly linear and the fluctuation is exactly `±c`; one contact
//! per vertical pair with force `(f_t, f_n, 0)` on the upper grain.
//! Tolerances: 1e-12 relative for identities exact by construction (the
//! lattice is symmetric about every bulk bin centre), 2 % for the packing
//! fraction (the 11-plane quadrature of a layered lattice), 0.5 % for the
//! cell integral of χ over grains at random heights.

mod common;

use common::{from_frame_zero, Owned, Random, Rng};
use grainflow_analyzer::analysis::{Analysis, Fluctuation, Settings};
use grainflow_analyzer::cg::BinProfile;
use grainflow_schemas::records::kind;
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord};

const RHO: f64 = 6.0 / std::f64::consts::PI;
const R: f64 = 0.5;

struct Lattice {
    dim: u32,
    columns: usize,
    layers: usize,
    shear_rate: f64,
    c: f64,
    f_t: f64,
    f_n: f64,
    chi_c: f64,
}

fn volume(dim: u32, r: f64) -> f64 {
    if dim == 3 {
        4.0 / 3.0 * std::f64::consts::PI * r.powi(3)
    } else {
        std::f64::consts::PI * r * r
    }
}

fn lattice(l: &Lattice, index: u64) -> Owned {
    let nz = if l.dim == 3 { l.columns } else { 1 };
    let mut grains = Vec::new();
    let mut id = 0u32;
    let mut column_ids = vec![Vec::new(); l.columns * nz];
    // Layer −1: bottom plate (velocity −U), layers 0..n: free, layer n: top plate.
    for k in -1..=(l.layers as i64) {
        for ix in 0..l.columns {
            for iz in 0..nz {
                let y = 0.5 + k as f64;
                let s = if (ix + iz) % 2 == 0 { 1.0 } else { -1.0 };
                let (kd, v) = if k < 0 {
                    (
                        kind::BOTTOM_PLATE,
                        [l.shear_rate * 0.0 - 0.5 * l.shear_rate, 0.0, 0.0],
                    )
                } else if k as usize == l.layers {
                    (
                        kind::TOP_PLATE,
                        [l.shear_rate * (l.layers as f64 + 0.5), 0.0, 0.0],
                    )
                } else {
                    let vz = if l.dim == 3 { s * l.c } else { 0.0 };
                    (kind::FREE, [l.shear_rate * y + s * l.c, 0.0, vz])
                };
                grains.push(GrainRecord {
                    id,
                    kind: kd,
                    radius: R,
                    mass: RHO * volume(l.dim, R),
                    position: [
                        0.5 + ix as f64,
                        y,
                        if l.dim == 3 { 0.5 + iz as f64 } else { 0.0 },
                    ],
                    velocity: v,
                    angular_velocity: [0.0; 3],
                });
                column_ids[ix * nz + iz].push(id);
                id += 1;
            }
        }
    }
    let mut contacts = Vec::new();
    for col in &column_ids {
        for w in col.windows(2) {
            contacts.push(ContactRecord {
                i: w[1],
                j: w[0],
                force: [l.f_t, l.f_n, 0.0],
                branch_i: [0.0, -R, 0.0],
                branch_j: [0.0, R, 0.0],
                overlap: 0.0,
                dissipation: l.chi_c,
                dissipation_dashpot: l.chi_c,
                ..Default::default()
            });
        }
    }
    let lx = l.columns as f64;
    let header = FrameHeader {
        dim: l.dim,
        frame_index: index,
        step: index * 100,
        box_lengths: [lx, l.layers as f64 + 2.0, if l.dim == 3 { lx } else { 0.0 }],
        bottom_velocity: [-0.5 * l.shear_rate, 0.0, 0.0],
        ..Default::default()
    };
    Owned::new(header, grains, contacts)
}

fn analyse(frames: &[Owned], fluctuation: Fluctuation) -> Analysis {
    common::analyse(
        Settings {
            fluctuation,
            ..from_frame_zero()
        },
        frames,
    )
}

fn close(a: f64, b: f64, rel: f64, scale: f64, what: &str) {
    assert!(
        (a - b).abs() <= rel * scale.max(b.abs()),
        "{what}: {a} vs {b} (relative tolerance {rel:e})"
    );
}

/// Bulk bins at least 2 d̄ away from both plates.
fn deep_bulk(p: &[BinProfile], layers: usize) -> Vec<&BinProfile> {
    p.iter()
        .filter(|b| b.y >= 2.5 && b.y <= layers as f64 - 2.5)
        .collect()
}

#[test]
fn lattice_fields_are_recovered_exactly_in_2d_and_3d() {
    for dim in [3u32, 2] {
        let l = Lattice {
            dim,
            columns: 4,
            layers: 10,
            shear_rate: 0.1,
            c: 0.03,
            f_t: -0.2,
            f_n: 1.0,
            // χ_c = −2 r f_t γ̇ makes χ = P (see the X identity below).
            chi_c: -2.0 * R * -0.2 * 0.1,
        };
        let frames: Vec<Owned> = (0..3).map(|k| lattice(&l, k)).collect();
        for mode in [Fluctuation::Ensemble, Fluctuation::Frame] {
            let report = analyse(&frames, mode).report();
            assert_eq!(report.frames.used, 3);
            let bins = deep_bulk(&report.profiles, l.layers);
            assert!(bins.len() >= 8, "{} deep bulk bins", bins.len());
            let v = volume(dim, R);
            let exact_phi = if dim == 3 {
                std::f64::consts::PI / 6.0
            } else {
                std::f64::consts::PI / 4.0
            };
            let mean_phi = bins.iter().map(|b| b.packing_fraction).sum::<f64>() / bins.len() as f64;
            eprintln!("dim {dim} {mode:?}: bulk phi {mean_phi} exact {exact_phi}");
            // Layered lattice: the 11-plane quadrature gives 0.541 on a layer
            // and 0.489 between layers (3D, computed by hand), mean 1.7 % low.
            // In 2D the chord 2√(r² − dy²) is steeper at the rim: 3.6 % low.
            let tol = if dim == 3 { 0.02 } else { 0.04 };
            close(mean_phi, exact_phi, tol, 0.0, "bulk packing fraction");
            let t_exact = if dim == 3 { l.c * l.c } else { 0.5 * l.c * l.c };
            for b in &bins {
                let phi = b.packing_fraction;
                let tag = format!("dim {dim} {mode:?} y {}", b.y);
                // φ by hand: Σ_k w_k (1/A) Σ_layers n S(y_b + k h − y_layer).
                let per_layer = if dim == 3 { 16.0 } else { 4.0 };
                let mut phi_hand = 0.0;
                for k in -5i32..=5 {
                    let ys = b.y + 0.2 * k as f64;
                    let w = (6 - k.abs()) as f64 / 36.0;
                    for layer in 0..l.layers {
                        let dy = ys - (0.5 + layer as f64);
                        let s2 = R * R - dy * dy;
                        if s2 > 0.0 {
                            let size = if dim == 3 {
                                std::f64::consts::PI * s2
                            } else {
                                2.0 * s2.sqrt()
                            };
                            phi_hand +=
                                w * per_layer * size / 16f64.powf(if dim == 3 { 1.0 } else { 0.5 });
                        }
                    }
                }
                close(phi, phi_hand, 1e-12, 0.0, &format!("{tag} phi by hand"));
                close(
                    b.velocity[0].get().unwrap(),
                    l.shear_rate * b.y,
                    1e-12,
                    0.0,
                    &format!("{tag} u_x"),
                );
                close(
                    b.granular_temperature.get().unwrap(),
                    t_exact,
                    1e-9,
                    0.0,
                    &format!("{tag} T"),
                );
                // Contact stress: the analytic F ⊗ ℓ sum per grain, −2 r F ⊗ ŷ / V_g, times φ.
                let s = &b.contact_stress;
                close(
                    s[1],
                    -2.0 * R * l.f_t / v * phi,
                    1e-12,
                    0.0,
                    &format!("{tag} sigma_con_xy"),
                );
                close(
                    s[4],
                    -2.0 * R * l.f_n / v * phi,
                    1e-12,
                    0.0,
                    &format!("{tag} sigma_con_yy"),
                );
                for k in [0, 2, 3, 5, 6, 7, 8] {
                    assert!(s[k].abs() < 1e-14, "{tag} sigma_con[{k}] = {}", s[k]);
                }
                // Kinetic stress −ρ u'⊗u'.
                let kin = &b.kinetic_stress;
                close(
                    kin[0],
                    -RHO * l.c * l.c * phi,
                    1e-9,
                    0.0,
                    &format!("{tag} sigma_kin_xx"),
                );
                if dim == 3 {
                    close(
                        kin[8],
                        -RHO * l.c * l.c * phi,
                        1e-9,
                        0.0,
                        &format!("{tag} sigma_kin_zz"),
                    );
                    close(
                        kin[2],
                        -RHO * l.c * l.c * phi,
                        1e-9,
                        0.0,
                        &format!("{tag} sigma_kin_xz"),
                    );
                } else {
                    assert!(kin[8].abs() < 1e-15 && kin[2].abs() < 1e-15);
                }
                assert!(kin[1].abs() < 1e-15, "{tag} sigma_kin_xy {}", kin[1]);
                // Compressive contacts give a positive pressure (tensile-positive σ).
                assert!(s[4] < 0.0 && b.pressure > 0.0, "{tag}: p {}", b.pressure);
                // Sign of the production: bottom plate to −x, γ̇ > 0, σ_xy > 0, P > 0.
                let g = b.shear_rate.get().unwrap();
                close(g, l.shear_rate, 1e-12, 0.0, &format!("{tag} shear rate"));
                assert!(b.stress[1] > 0.0, "{tag}: sigma_xy {}", b.stress[1]);
                let p = b.production.get().unwrap();
                assert!(p > 0.0, "{tag}: P {p}");
                close(p, b.stress[1] * g, 1e-12, 0.0, &format!("{tag} P = σ_xy γ̇"));
                // No flux: q_y and D vanish (checkerboard), χ = P by the choice of χ_c.
                let scale = b.dissipation;
                assert!(
                    b.energy_flux.abs() < 1e-12 * scale,
                    "{tag}: q_y {}",
                    b.energy_flux
                );
                assert!(b.diffusion.get().unwrap().abs() < 1e-10 * scale, "{tag}: D");
                close(
                    b.dissipation,
                    l.chi_c / v * phi,
                    1e-12,
                    0.0,
                    &format!("{tag} chi"),
                );
                close(b.dissipation, p, 1e-12, 0.0, &format!("{tag} chi = P"));
                assert!(b.residual.get().unwrap().abs() < 1e-10 * scale, "{tag}: R");
                // 𝒳 = μ² g d̄/√T when D = 0 (and R = 0).
                let mu = b.friction.get().unwrap();
                let x = b.dissipation_scaled.get().unwrap();
                let gds = b.fluidity_scaled.get().unwrap();
                close(
                    x,
                    mu * mu * gds,
                    1e-10,
                    0.0,
                    &format!("{tag} X = mu^2 g d/sqrt T"),
                );
                // κ undefined: dT/dy = 0; reported as such.
                assert_eq!(b.conductivity.reason(), Some("dT/dy = 0"), "{tag}");
            }
            // Bulk figures are finite and the homogeneous run gives one point.
            assert!(report.homogeneous);
            let fits = report.coefficients.as_ref().unwrap();
            assert!(fits.n_points <= 1);
        }
    }
}

#[test]
fn cell_integral_of_dissipation_equals_the_contact_sum() {
    for dim in [3u32, 2] {
        let mut rng = Rng::new(11 + dim as u64);
        let (lx, height, n) = (6.0, 12.0, 3000);
        let mut grains = vec![
            GrainRecord {
                id: 0,
                kind: kind::BOTTOM_PLATE,
                radius: 0.5,
                mass: 1.0,
                position: [1.0, -0.5, 0.0],
                ..Default::default()
            },
            GrainRecord {
                id: 1,
                kind: kind::TOP_PLATE,
                radius: 0.5,
                mass: 1.0,
                position: [1.0, height + 0.5, 0.0],
                ..Default::default()
            },
        ];
        for k in 0..n {
            let r = 0.5 * (0.85 + 0.3 * rng.uniform());
            let y = r + (height - 2.0 * r) * rng.uniform();
            grains.push(GrainRecord {
                id: 2 + k,
                kind: kind::FREE,
                radius: r,
                mass: RHO * volume(dim, r),
                position: [lx * rng.uniform(), y, 0.0],
                ..Default::default()
            });
        }
        let mut contacts = Vec::new();
        let mut total = 0.0;
        for k in 0..n {
            // Free–free with the next grain, and every 10th grain with a plate.
            let chi = rng.uniform();
            total += chi;
            contacts.push(ContactRecord {
                i: 2 + k,
                j: 2 + (k + 1) % n,
                dissipation: chi,
                ..Default::default()
            });
            if k % 10 == 0 {
                let chi = rng.uniform();
                total += chi;
                contacts.push(ContactRecord {
                    i: (k / 10) % 2,
                    j: 2 + k,
                    dissipation: chi,
                    ..Default::default()
                });
            }
        }
        let header = FrameHeader {
            dim,
            box_lengths: [lx, height + 2.0, if dim == 3 { lx } else { 0.0 }],
            ..Default::default()
        };
        let f = Owned::new(header, grains, contacts);
        let report = analyse(&[f], Fluctuation::Ensemble).report();
        let integral = report.dissipation_total.unwrap();
        let rel = (integral - total).abs() / total;
        eprintln!("dim {dim}: cell integral {integral} contact sum {total} relative {rel:e}");
        assert!(
            rel < 5e-3,
            "dim {dim}: relative difference {rel:e} (tolerance 5e-3)"
        );
    }
}

/// The lattice flow mirrored in x (`u_x → −u_x`, `F_x → −F_x`): `γ̇` and
/// `σ_xy` change sign, as above the velocity maximum of a chute between
/// plates at rest. `P = σ_xy γ̇` stays positive and `μ`, `I` and `g d̄/√T`
/// are magnitudes: the same as the unmirrored flow's, bin by bin, and
/// equal to `|σ_xy|/p` and `|γ̇| d̄ √(ρ/p)` formed from the bin's own
/// values. (With signed values every mirrored bin would have `I < 0` and
/// fail analyzer/README.md, Fits and the exponent r `I > 1e-6`.)
#[test]
fn a_flow_sheared_the_other_way_has_the_same_friction_and_inertial_number() {
    let lattice_with = |shear_rate: f64, f_t: f64| Lattice {
        dim: 3,
        columns: 4,
        layers: 10,
        shear_rate,
        c: 0.03,
        f_t,
        f_n: 1.0,
        chi_c: -2.0 * R * f_t * shear_rate,
    };
    let profile = |l: &Lattice| {
        let frames: Vec<Owned> = (0..3).map(|k| lattice(l, k)).collect();
        analyse(&frames, Fluctuation::Ensemble).report().profiles
    };
    let forward = profile(&lattice_with(0.1, -0.2));
    let mirrored = profile(&lattice_with(-0.1, 0.2));
    let bins = deep_bulk(&mirrored, 10);
    assert!(bins.len() >= 8, "{} deep bulk bins", bins.len());
    for b in bins {
        let f = forward.iter().find(|f| f.y == b.y).expect("the same grid");
        let tag = format!("y {}", b.y);
        let g = b.shear_rate.get().unwrap();
        assert!(
            g < 0.0 && b.stress[1] < 0.0,
            "{tag}: γ̇ {g}, σ_xy {}",
            b.stress[1]
        );
        assert!(b.production.get().unwrap() > 0.0, "{tag}: P");
        let mu = b.friction.get().unwrap();
        close(
            mu,
            b.stress[1].abs() / b.pressure,
            1e-12,
            0.0,
            &format!("{tag} μ"),
        );
        close(
            mu,
            f.friction.get().unwrap(),
            1e-12,
            0.0,
            &format!("{tag} μ mirrored"),
        );
        let rho = b.grain_density.get().unwrap();
        let d = 2.0 * R;
        let i = b.inertial_number.get().unwrap();
        close(
            i,
            g.abs() * d * (rho / b.pressure).sqrt(),
            1e-12,
            0.0,
            &format!("{tag} I"),
        );
        close(
            i,
            f.inertial_number.get().unwrap(),
            1e-12,
            0.0,
            &format!("{tag} I mirrored"),
        );
        let gds = b.fluidity_scaled.get().unwrap();
        assert!(gds > 0.0, "{tag}: g d/√T {gds}");
        close(
            gds,
            f.fluidity_scaled.get().unwrap(),
            1e-12,
            0.0,
            &format!("{tag} g d/√T mirrored"),
        );
    }
}
