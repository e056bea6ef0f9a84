//! Energy ledger closure: the SI settling test (validation item 4) and oblique
//! binary impacts with the Coulomb cap checked at every step (item 9).

mod common;

use common::{grain, open_box};
use grainflow_sim::material::{DampingConvention, Material};
use grainflow_sim::math::{Vect, D3};
use grainflow_sim::system::System;
use grainflow_testkit::sim::settling_drift;

/// SI settling test: 200 grains, g = 1e-7, floor at y = 0, velocity std 1e-4.
/// The drift `(E + dissipated − work − E0)/E0` after t = 4e4 (all grains at
/// rest on the floor by then) for dt in {0.8, 0.4, 0.2, 0.1}.
#[test]
#[ignore = "slow group: cargo test --release --workspace -- --ignored"]
fn settling_ledger_drift_is_second_order() {
    let dts = [0.8, 0.4, 0.2, 0.1];
    let drifts: Vec<f64> = dts
        .iter()
        .map(|&dt| settling_drift(dt, 4e4).unwrap().0)
        .collect();
    println!("| dt | drift | order |");
    for k in 0..dts.len() {
        let order = if k > 0 {
            format!("{:.2}", (drifts[k - 1] / drifts[k]).abs().ln() / 2f64.ln())
        } else {
            "-".into()
        };
        println!("| {} | {:.3e} | {} |", dts[k], drifts[k], order);
    }
    // simulator/README.md, Validation: below 0.1 % at dt = 0.2 (the paper reports 0.5 %).
    assert!(drifts[2].abs() < 1e-3, "drift at dt = 0.2: {}", drifts[2]);
    for k in 1..dts.len() {
        let order = (drifts[k - 1] / drifts[k]).abs().ln() / 2f64.ln();
        assert!(
            order >= 1.8,
            "observed order {order} between dt = {} and {}",
            dts[k - 1],
            dts[k]
        );
    }
}

struct Impact {
    /// Ledger error over the collision relative to the impact energy.
    ledger_error: f64,
    /// Largest `| |F_t| − μ|F_n| | / |F_n|` over sliding steps.
    cap_error: f64,
    /// Steps on which the contact slid.
    sliding_steps: usize,
    /// Tangential restitution-like ratio: rebound angle data (for the log).
    rebound_speed: f64,
}

/// Two d = 1 spheres, relative speed 0.01 at angle `theta` from the normal,
/// normal along x at first touch, default material with `paper` damping.
fn oblique(theta_deg: f64, dt: f64) -> Impact {
    let v = 0.01;
    let th = theta_deg.to_radians();
    let (vx, vy) = (0.5 * v * th.cos(), 0.5 * v * th.sin());
    let g = vec![
        grain::<D3>(0, 1.0, &[4.0, 5.0, 5.0], &[vx, vy, 0.0]),
        grain::<D3>(1, 1.0, &[5.0 + 1e-9, 5.0, 5.0], &[-vx, -vy, 0.0]),
    ];
    let setup = open_box::<D3>(10.0, dt, DampingConvention::Paper, 0.7, g);
    let mut s = System::new(&setup, 1).unwrap();
    let ledger = |s: &System<D3>| {
        s.stored().total() + s.cumulative.dissipated() - s.cumulative.external_work()
    };
    let l0 = ledger(&s);
    let impact = 0.5 * 0.5 * v * v;
    let mu = Material::default().friction;
    let (mut touched, mut cap_error, mut sliding_steps) = (false, 0.0f64, 0usize);
    for _ in 0..10_000_000 {
        s.step().unwrap();
        let mut n_contacts = 0;
        s.for_each_contact(|c| {
            n_contacts += 1;
            let n = c.branch_i * (-1.0 / c.branch_i.norm());
            let fnm = c.force.dot(n);
            let ft = (c.force - n * fnm).norm();
            if c.sliding {
                sliding_steps += 1;
                cap_error = cap_error.max((ft - mu * fnm.abs()).abs() / fnm.abs());
            } else {
                assert!(
                    ft <= mu * fnm.abs() * (1.0 + 1e-12),
                    "stuck contact above the cap"
                );
            }
        });
        if n_contacts > 0 {
            touched = true;
        } else if touched {
            break;
        }
    }
    let rebound_speed = (s.vel[1] - s.vel[0]).norm();
    Impact {
        ledger_error: (ledger(&s) - l0) / impact,
        cap_error,
        sliding_steps,
        rebound_speed,
    }
}

#[test]
fn oblique_impacts_cap_the_tangential_force_and_close_the_ledger() {
    println!(
        "| angle | ledger error / impact energy | sliding steps | max cap error | rebound speed |"
    );
    for theta in [0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 70.0, 80.0] {
        let r = oblique(theta, 0.002);
        println!(
            "| {theta} | {:.3e} | {} | {:.1e} | {:.6e} |",
            r.ledger_error, r.sliding_steps, r.cap_error, r.rebound_speed
        );
        assert!(
            r.ledger_error.abs() < 1e-5,
            "ledger at {theta} deg: {}",
            r.ledger_error
        );
        assert!(
            r.cap_error < 1e-12,
            "Coulomb cap at {theta} deg: {}",
            r.cap_error
        );
        if theta >= 45.0 {
            assert!(
                r.sliding_steps > 0,
                "a {theta} deg impact at mu = 0.15 must slide"
            );
        }
    }
}

#[test]
fn oblique_impact_ledger_error_falls_at_second_order() {
    let dts = [0.2, 0.1, 0.05, 0.01];
    for theta in [30.0, 60.0] {
        let errs: Vec<f64> = dts
            .iter()
            .map(|&dt| oblique(theta, dt).ledger_error)
            .collect();
        println!("angle {theta}: | dt | ledger error / impact energy | order |");
        for k in 0..dts.len() {
            let order = if k > 0 {
                format!(
                    "{:.2}",
                    (errs[k - 1] / errs[k]).abs().ln() / (dts[k - 1] / dts[k]).ln()
                )
            } else {
                "-".into()
            };
            println!("| {} | {:.3e} | {} |", dts[k], errs[k], order);
        }
        // Overall order from the coarsest to the finest step.
        let order = (errs[0] / errs[3]).abs().ln() / (dts[0] / dts[3]).ln();
        assert!(order > 1.8, "overall order {order} at {theta} deg");
    }
}
