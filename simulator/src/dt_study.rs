//! Speed against error: a scene run briefly at a few time steps, each from
//! the same initial state over the same simulated time, with the wall time
//! per unit of simulated time and the energy ledger's drift of each
//! (`grainflow-sim check SCENE --dt-study`, and the throughput benchmark's
//! table). A user chooses `dt` by these numbers: the drift falls as `dt²`
//! while the cost grows as `1/dt`, until the step is unstable.
//!
//! The drift is the run guard's (`crate::run`): `(stored + dissipated −
//! work − initial)` over the largest of `|initial|`, `|dissipated|`,
//! `|work|`, the largest magnitude it reached, sampled every step. A time
//! step is *unstable* when a step fails (a blow-up, a NaN, a grain the list
//! cannot follow) or two grains overlap by more than a quarter of the
//! smaller diameter (checked every 50 steps).
//!
//! The simulated time is the same for every `dt` and chosen so that the
//! whole study fits a wall-time budget: a calibration of a few steps at the
//! smallest `dt` measures the cost of a step, and each `dt` then runs
//! `T/dt` steps with `T = budget · (steps per second) / Σ 1/dt`.

use crate::math::Dim;
use crate::setup::{Setup, SetupError};
use crate::system::System;
use serde::Serialize;
use std::time::Instant;

/// Steps of the calibration.
const CALIBRATION_STEPS: u64 = 20;
/// Steps between overlap checks.
const OVERLAP_EVERY: u64 = 50;
/// Most steps a study may plan over all its time steps.
pub const MAX_STEPS: f64 = 1e10;

/// One time step of a study.
#[derive(Clone, Debug, Serialize)]
pub struct DtPoint {
    /// The time step.
    pub dt: f64,
    /// Steps run (fewer than asked when unstable).
    pub steps: u64,
    /// Wall seconds of those steps.
    pub wall_seconds: f64,
    /// Wall seconds per unit of simulated time.
    pub wall_per_unit_time: f64,
    /// Largest `|drift|` of the ledger over the run (`None` when no step
    /// ran, or when the scene has no energy, dissipation or work to
    /// compare it with).
    pub max_abs_drift: Option<f64>,
    /// `None` when stable; otherwise why not.
    pub unstable: Option<String>,
}

/// A study: the points in the order of their `dt`.
#[derive(Clone, Debug, Serialize)]
pub struct DtStudy {
    /// Simulated time of every point.
    pub simulated_time: f64,
    /// Worker threads.
    pub threads: usize,
    /// The points, by increasing `dt`.
    pub points: Vec<DtPoint>,
}

impl DtStudy {
    /// The largest stable `dt` of the study.
    pub fn largest_stable_dt(&self) -> Option<f64> {
        self.points
            .iter()
            .filter(|p| p.unstable.is_none())
            .map(|p| p.dt)
            .fold(None, |m, dt| Some(m.map_or(dt, |m: f64| m.max(dt))))
    }
}

/// How long a study runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Length {
    /// About this many wall seconds in all (the simulated time from a
    /// calibration: machine-dependent).
    WallSeconds(f64),
    /// This simulated time at every `dt` (reproducible).
    SimulatedTime(f64),
}

/// Runs `setup` at each of `dts` (positive; sorted and deduplicated here)
/// for `length` on `threads` threads (0: all cores). `progress(done,
/// total)` is called every few steps with the steps done and planned over
/// the whole study.
///
/// # Errors
/// The setup is invalid at one of the time steps.
pub fn study<D: Dim>(
    setup: &Setup<D>,
    dts: &[f64],
    length: Length,
    threads: usize,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<DtStudy, SetupError> {
    let mut dts: Vec<f64> = dts.iter().copied().filter(|d| *d > 0.0).collect();
    dts.sort_by(f64::total_cmp);
    dts.dedup();
    let at = |dt: f64| Setup {
        dt,
        ..setup.clone()
    };
    let Some(&dt_min) = dts.first() else {
        return Ok(DtStudy {
            simulated_time: 0.0,
            threads,
            points: Vec::new(),
        });
    };
    let largest = dts[dts.len() - 1];
    let (simulated_time, threads) = match length {
        Length::SimulatedTime(t) => (
            t.max(0.0),
            // As System::new counts them.
            if threads == 0 {
                rayon::current_num_threads()
            } else {
                threads
            },
        ),
        Length::WallSeconds(budget) => {
            // Calibration: the cost of a step.
            let mut s = System::new(&at(dt_min), threads)?;
            let t = Instant::now();
            let mut calibrated = 0;
            while calibrated < CALIBRATION_STEPS && s.step().is_ok() {
                calibrated += 1;
            }
            let per_step = t.elapsed().as_secs_f64() / calibrated.max(1) as f64;
            let inverse_sum: f64 = dts.iter().map(|d| 1.0 / d).sum();
            // At least ten steps of the largest dt.
            let time = (budget.max(0.0) / per_step.max(1e-12) / inverse_sum).max(10.0 * largest);
            (time, s.threads())
        }
    };
    let planned: f64 = dts
        .iter()
        .map(|dt| (simulated_time / dt).round().max(1.0))
        .sum();
    if planned.is_nan() || planned > MAX_STEPS {
        return Err(SetupError::Invalid {
            what: format!(
                "the dt study would take {planned:.3e} steps (a simulated time of {simulated_time:e} at dt down to {dt_min:e}), more than {MAX_STEPS:e}; choose a shorter study time or larger time steps"
            ),
        });
    }
    let plan: Vec<u64> = dts
        .iter()
        .map(|dt| ((simulated_time / dt).round() as u64).max(1))
        .collect();
    let total: u64 = plan.iter().sum();
    let mut done = 0;
    let mut points = Vec::with_capacity(dts.len());
    for (&dt, &steps) in dts.iter().zip(&plan) {
        let p = point(&at(dt), steps, threads, &mut |k| progress(done + k, total))?;
        done += steps;
        progress(done, total);
        points.push(p);
    }
    Ok(DtStudy {
        simulated_time,
        threads,
        points,
    })
}

/// `setup` (at its own `dt`) for `steps` steps on `threads` threads: one
/// point of a study. `progress(k)` is called every few steps with the steps
/// done.
///
/// # Errors
/// The setup is invalid.
pub fn point<D: Dim>(
    setup: &Setup<D>,
    steps: u64,
    threads: usize,
    progress: &mut dyn FnMut(u64),
) -> Result<DtPoint, SetupError> {
    let mut s = System::new(setup, threads)?;
    let initial = s.stored().total();
    let (c0d, c0w) = (s.cumulative.dissipated(), s.cumulative.external_work());
    let mut max_drift: Option<f64> = None;
    let mut unstable = None;
    let t = Instant::now();
    let mut k = 0;
    // In batches up to the next overlap check ([`System::advance`]: one
    // entry into the thread pool per batch).
    while k < steps && unstable.is_none() {
        let batch = (steps - k).min(OVERLAP_EVERY - k % OVERLAP_EVERY);
        let mut done = 0;
        let mut nan_at = None;
        let r = s.advance(batch, |s| {
            done += 1;
            let dissipated = s.cumulative.dissipated() - c0d;
            let work = s.cumulative.external_work() - c0w;
            if let Some(drift) =
                crate::run::ledger_drift(s.stored().total(), initial, dissipated, work)
            {
                if drift.is_nan() {
                    nan_at.get_or_insert(s.step);
                } else if nan_at.is_none() {
                    max_drift = Some(max_drift.map_or(drift.abs(), |m| m.max(drift.abs())));
                }
            }
        });
        k += done;
        if let Err(e) = r {
            unstable = Some(e.to_string());
        } else if let Some(step) = nan_at {
            unstable = Some(format!("the ledger is NaN at step {step}"));
        } else if k % OVERLAP_EVERY == 0 {
            if let Err(e) = s.check_overlaps() {
                unstable = Some(e.to_string());
            }
            progress(k);
        }
    }
    let wall = t.elapsed().as_secs_f64();
    Ok(DtPoint {
        dt: setup.dt,
        steps: k,
        wall_seconds: wall,
        wall_per_unit_time: if k > 0 {
            wall / (k as f64 * setup.dt)
        } else {
            0.0
        },
        max_abs_drift: max_drift,
        unstable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::D3;

    /// The SI settling test (simulator/README.md, Energy ledger): the ledger
    /// error of velocity Verlet falls with `dt`; at dt 0.1 and 0.2 the drift
    /// stays below 1e-4 (the settling test's bound at dt 0.2 is ten times
    /// smaller); a step far past the contact time (dt 40: t_c/dt < 1)
    /// is unstable or drifts by more than a percent.
    #[test]
    fn drift_falls_with_dt_and_a_huge_step_is_flagged() {
        let setup = crate::scenarios::settling::<D3>(200, 0.2, 7);
        let mut calls = 0;
        let length = Length::SimulatedTime(2000.0);
        let st = study(
            &setup,
            &[0.4, 0.1, 0.2, 0.2, 40.0],
            length,
            1,
            &mut |d, t| {
                assert!(d <= t);
                calls += 1;
            },
        )
        .unwrap();
        assert!(calls > 0);
        let dts: Vec<f64> = st.points.iter().map(|p| p.dt).collect();
        assert_eq!(dts, [0.1, 0.2, 0.4, 40.0], "sorted and deduplicated");
        let drift = |k: usize| st.points[k].max_abs_drift.unwrap();
        for k in 0..3 {
            assert!(st.points[k].unstable.is_none(), "{:?}", st.points[k]);
        }
        assert!(drift(0) < 1e-4 && drift(1) < 1e-4, "{:?}", st.points);
        assert!(
            drift(0) < drift(1) && drift(1) < drift(2),
            "{:?}",
            st.points
        );
        let huge = &st.points[3];
        assert!(
            huge.unstable.is_some() || huge.max_abs_drift.unwrap() > 1e-2,
            "{huge:?}"
        );
        assert!(st.largest_stable_dt().unwrap() >= 0.4);
        // A study of more than MAX_STEPS steps is refused before it starts.
        let e = study(
            &setup,
            &[1e-8, 2e-8],
            Length::SimulatedTime(1e12),
            1,
            &mut |_, _| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("steps"), "{e}");
        // Every point covers the same simulated time (to one step).
        for p in &st.points[..3] {
            assert!(
                (p.steps as f64 * p.dt - st.simulated_time).abs() <= p.dt,
                "{p:?}"
            );
        }
    }
}
