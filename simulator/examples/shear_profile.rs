//! Profiling driver: a tiled sheared 3D cell (`cargo run --release --example shear_profile -- THREADS STEPS FRICTION [SKIN]`).
use grainflow_sim::math::D3;
use grainflow_sim::packing::cell;
use grainflow_sim::system::System;
use grainflow_testkit::sim::{cell_params, sheared_setup, tile};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let threads: usize = a.get(1).map_or(1, |s| s.parse().unwrap());
    let steps: u64 = a.get(2).map_or(2000, |s| s.parse().unwrap());
    let friction: f64 = a.get(3).map_or(0.15, |s| s.parse().unwrap());
    let p = cell_params(3, vec![8.0, 8.0], 1000);
    let c = cell::<D3>(&p, Some(std::path::Path::new("/tmp/gfcache")), 2).unwrap();
    let reps: usize = std::env::var("TILE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let c = tile(&c, reps, reps);
    let mut setup = sheared_setup(&c, friction);
    if let Some(skin) = a.get(4) {
        setup.skin = skin.parse().unwrap();
    }
    let mut s = System::new(&setup, threads).unwrap();
    for _ in 0..500 {
        s.step().unwrap();
    }
    let t = std::time::Instant::now();
    let r0 = s.rebuilds;
    for _ in 0..steps {
        s.step().unwrap();
    }
    let el = t.elapsed().as_secs_f64();
    println!("{} grains, {:.3e} grain-steps/s, pairs listed/grain?, contacts/grain {:.2}, rebuild every {:.1} steps",
        s.len(), steps as f64 * s.len() as f64 / el, s.contact_count() as f64 / s.len() as f64, steps as f64 / (s.rebuilds - r0).max(1) as f64);
}
