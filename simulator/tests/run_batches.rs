//! The run loop's batches (`Observer::quiet_steps`, `System::advance`): a
//! run whose observer declares its quiet steps gives the thermo records and
//! summary of a run that calls the observer at every step, bit for bit, on
//! one and two threads, and the observer is still called at every step it
//! asked for.

use grainflow_sim::math::D3;
use grainflow_sim::packing::cell;
use grainflow_sim::run::{run_observed, write_thermo_line, Observer, RunOptions, Summary, Thermo};
use grainflow_sim::system::System;
use grainflow_testkit::sim::{cell_params, sheared_setup};

/// An observer that acts every `every` steps (`every = 0`: at every step,
/// declaring no quiet steps) and records when it was called.
struct Cadence {
    every: u64,
    before: Vec<u64>,
    after: Vec<u64>,
    thermo: Vec<u8>,
}

impl Observer<D3> for Cadence {
    fn quiet_steps(&self, s: &System<D3>) -> u64 {
        match self.every {
            0 => 0,
            e => (s.step / e + 1) * e - 1 - s.step,
        }
    }
    fn before_step(&mut self, s: &mut System<D3>) {
        self.before.push(s.step);
    }
    fn after_step(&mut self, s: &System<D3>) -> Result<bool, String> {
        self.after.push(s.step);
        Ok(false)
    }
    fn thermo(&mut self, t: &Thermo) -> Result<(), String> {
        write_thermo_line(&mut self.thermo, t).map_err(|e| e.to_string())
    }
}

fn run(threads: usize, every: u64) -> (Summary, Cadence) {
    let c = cell::<D3>(&cell_params(3, vec![5.0, 5.0], 150), None, 1).expect("cell");
    let setup = sheared_setup(&c, 0.15);
    let mut s = System::new(&setup, threads).expect("system");
    let opts = RunOptions {
        steps: 500,
        thermo_every: 45,
        progress: false,
        average_after: Some(100),
        max_drift: None,
        checkpoint_every: 0,
    };
    let mut obs = Cadence {
        every,
        before: Vec::new(),
        after: Vec::new(),
        thermo: Vec::new(),
    };
    let summary = run_observed(&mut s, "batches", &opts, &mut obs).expect("run");
    (summary, obs)
}

#[test]
fn batched_steps_change_nothing_and_the_observer_is_called_when_it_asks() {
    let (reference, every_step) = run(1, 0);
    assert_eq!(every_step.after, (1..=500).collect::<Vec<_>>());
    for threads in [1, 2] {
        for every in [7, 100] {
            let (summary, obs) = run(threads, every);
            let what = format!("{threads} threads, acting every {every} steps");
            assert_eq!(obs.thermo, every_step.thermo, "{what}: thermo records");
            for (a, b) in [
                (summary.mu_plate, reference.mu_plate),
                (summary.top_pressure, reference.top_pressure),
                (summary.phi_bulk, reference.phi_bulk),
            ] {
                assert!(a.is_some(), "{what}: summary");
                assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{what}: summary");
            }
            assert_eq!(summary.steps, 500, "{what}");
            // Every step the observer acts at, and the step before it, has
            // its calls; the others are batched (at most 32 steps a batch).
            for k in (every..=500).step_by(every as usize) {
                assert!(obs.after.contains(&k), "{what}: after_step at {k}");
                assert!(
                    obs.before.contains(&(k - 1)),
                    "{what}: before_step at {}",
                    k - 1
                );
            }
            assert!(obs.after.len() < 500, "{what}: {} calls", obs.after.len());
            assert!(
                obs.after.windows(2).all(|w| w[1] - w[0] <= 33),
                "{what}: a batch longer than 32 steps"
            );
        }
    }
}
