//! Per-contact records of the frames (what the simulator publishes).
//!
//! Regression: toggling the per-contact dissipation records on for the frame
//! steps only (as `grainflow-sim run --publish --frames-every K` does) with
//! two worker threads and neighbour-list rebuilds in between used to panic in
//! the parallel pair pass (records of a stale length split with the list).
//! The test also checks the records against an independent figure: on every
//! recorded step, the sum of the contacts' dissipation equals the system's
//! dissipation of that step (`last_step_dissipation`, accumulated in the
//! force pass), to 1e-12 relative, for each of the three parts.

use grainflow_sim::math::D3;
use grainflow_sim::packing::cell;
use grainflow_sim::system::System;
use grainflow_testkit::sim::{cell_params, sheared_setup};

#[test]
fn contact_dissipation_records_toggled_per_frame_sum_to_the_step_dissipation() {
    let dir = std::env::temp_dir().join("grainflow-frame-records-test-cells");
    let p = cell_params(3, vec![6.0, 6.0], 400);
    let c = cell::<D3>(&p, Some(&dir), 2).expect("cell");
    let setup = sheared_setup(&c, 0.5);
    let mut s = System::new(&setup, 2).unwrap();
    let (mut recorded, mut checked_parts) = (0, 0);
    let rebuilds0 = s.rebuilds;
    let mut k = 0u64;
    while s.rebuilds - rebuilds0 < 6 && k < 60_000 {
        k += 1;
        let on = k % 7 == 6;
        s.set_record(on);
        s.step().unwrap();
        if !on {
            continue;
        }
        recorded += 1;
        let (mut d, mut sl, mut st, mut n) = (0.0, 0.0, 0.0, 0u64);
        s.for_each_contact(|v| {
            d += v.dissipation.dashpot;
            sl += v.dissipation.slip;
            st += v.dissipation.stiffness;
            n += 1;
        });
        assert_eq!(n, s.pair_contact_count());
        let want = s.last_step_dissipation();
        for (got, want) in [(d, want.dashpot), (sl, want.slip), (st, want.stiffness)] {
            if want != 0.0 {
                checked_parts += 1;
            }
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1e-300),
                "step {}: contacts {got:e}, step total {want:e}",
                s.step
            );
        }
    }
    assert!(
        s.rebuilds - rebuilds0 >= 6,
        "no rebuilds between frames in {k} steps"
    );
    assert!(
        recorded > 100 && checked_parts > recorded,
        "{recorded} {checked_parts}"
    );
    println!(
        "{k} steps, {recorded} recorded, {} rebuilds",
        s.rebuilds - rebuilds0
    );
}
