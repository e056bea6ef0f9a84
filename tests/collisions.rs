//! Binary collisions against closed forms and simulator/README.md, Contact law reference values
//! (validation items 1, 2 and 9 of the simulator issue).

mod common;

use common::{grain, open_box};
use grainflow_sim::material::DampingConvention;
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::system::System;

/// Head-on collision of two d = 1 grains approaching at relative speed `v`.
/// Returns (restitution, contact time, max overlap).
fn head_on<D: Dim>(damping: DampingConvention, e: f64, v: f64, dt: f64) -> (f64, f64, f64) {
    let g = vec![
        grain::<D>(0, 1.0, &[4.0, 5.0, 5.0], &[0.5 * v, 0.0, 0.0]),
        grain::<D>(1, 1.0, &[5.0 + 1e-9, 5.0, 5.0], &[-0.5 * v, 0.0, 0.0]),
    ];
    let setup = open_box::<D>(10.0, dt, damping, e, g);
    let mut s = System::new(&setup, 1).unwrap();
    let idx = |s: &System<D>, id| s.id.iter().position(|&x| x == id).unwrap();
    let (mut t_in, mut t_out, mut max_overlap) = (None, None, 0.0f64);
    for _ in 0..10_000_000 {
        s.step().unwrap();
        let (a, b) = (idx(&s, 0), idx(&s, 1));
        let gap = (s.pos[b] - s.pos[a]).norm() - 1.0;
        if gap < 0.0 {
            t_in.get_or_insert(s.time);
            max_overlap = max_overlap.max(-gap);
        } else if t_in.is_some() {
            t_out = Some(s.time);
            break;
        }
    }
    let (a, b) = (idx(&s, 0), idx(&s, 1));
    let rel = (s.vel[b] - s.vel[a]).get(0);
    (rel / v, t_out.unwrap() - t_in.unwrap(), max_overlap)
}

#[test]
fn restitution_of_each_damping_convention() {
    for (label, d, e, want, tol) in [
        ("paper", DampingConvention::Paper, 0.7, 0.7877, 0.002),
        ("tsuji", DampingConvention::Tsuji, 0.7, 0.7182, 0.002),
    ] {
        let (r3, _, _) = head_on::<D3>(d, e, 1e-3, 0.01);
        let (r2, _, _) = head_on::<D2>(d, e, 1e-3, 0.01);
        println!("{label}: restitution 3D {r3:.5}, 2D {r2:.5} (want {want} ± {tol})");
        assert!((r3 - want).abs() < tol, "{label} 3D: {r3}");
        assert!((r2 - want).abs() < tol, "{label} 2D: {r2}");
    }
    for e in [0.1, 0.3, 0.5, 0.7, 0.9] {
        let (r, _, _) = head_on::<D3>(DampingConvention::Exact, e, 1e-3, 0.01);
        println!("exact e = {e}: restitution {r:.5}");
        assert!((r - e).abs() < 0.001, "exact at e = {e}: {r}");
    }
}

#[test]
fn restitution_does_not_depend_on_impact_speed() {
    let (slow, _, _) = head_on::<D3>(DampingConvention::Paper, 0.7, 1e-4, 0.01);
    let (fast, _, _) = head_on::<D3>(DampingConvention::Paper, 0.7, 1e-2, 0.01);
    println!("paper restitution at v = 1e-4: {slow:.5}; at 1e-2: {fast:.5}");
    assert!((slow - fast).abs() < 0.002);
}

#[test]
fn elastic_collision_matches_hertz() {
    for v in [1e-4, 1e-2] {
        let (r, tc, dmax) = head_on::<D3>(DampingConvention::None, 0.7, v, 0.01);
        let (m, rs, e): (f64, f64, f64) = (0.5, 0.25, 1.0);
        let tc_hertz = 2.868 * (m * m / (rs * e * e * v)).powf(0.2);
        let d_hertz = (15.0 * m * v * v / (16.0 * e * rs.sqrt())).powf(0.4);
        println!("v = {v}: restitution {r:.6}, contact time {tc:.4} (Hertz {tc_hertz:.4}), max overlap {dmax:.6e} (Hertz {d_hertz:.6e})");
        assert!((r - 1.0).abs() < 1e-4);
        assert!((tc / tc_hertz - 1.0).abs() < 0.005);
        assert!((dmax / d_hertz - 1.0).abs() < 0.005);
    }
}
