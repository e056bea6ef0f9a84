use grainflow_sim::math::D3;
use grainflow_sim::packing::{cell, CellParams};
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(2000);
    let p = CellParams { dim: 3, cross_section: vec![10.0, 10.0], grains: n, polydispersity: 0.15, plate_thickness: 1.5, seed: 1, pressure: 1e-5, effective_youngs_modulus: 1.0, density: 6.0 / std::f64::consts::PI };
    let t = std::time::Instant::now();
    let c = cell::<D3>(&p, None, 2).unwrap();
    println!("{} grains, box {:?}, {:.1}s", c.grains.len(), c.box_lengths, t.elapsed().as_secs_f64());
}
