//! What kind of run it is and whether it reached a steady state by the
//! issue-22 criteria (analyzer/README.md, profiles.json: `family`,
//! `steady_state`): pure functions of what the frames and the report say.
//!
//! # Family
//! From the frames: whether there are plates, the gravity vector `g` (first
//! frame) and whether the bottom plate moved in any frame (`U ≠ 0`):
//!
//! | plates | `g` | bottom plate | family |
//! |---|---|---|---|
//! | yes | 0 | moving | `simple-shear` |
//! | yes | along −y only (`g_x = g_z = 0`) | moving | `shear-gravity` |
//! | yes | with an x or z component | moving | `moving-plate` |
//! | yes | with an x component | at rest | `chute` |
//! | otherwise | | | `other` |
//!
//! # Steady state
//! Three criteria, each with its figure:
//! 1. stationary: the analyzer's drift test (bulk `μ`, `T`, `R`, second
//!    half against first half, `|z| < --drift-z`); figure: the largest
//!    `|z|`;
//! 2. residual: the rms of `|R + D^spin|/χ` over the bulk bins below
//!    [`STEADY_RESIDUAL_RMS`] (0.1): the budget closed with the spin part
//!    of the contact energy flux ([`crate::cg::fields`]), which the paper's
//!    `R` leaves out, so that the criterion measures whether the run is
//!    steady rather than what the paper's approximation costs (the paper's
//!    rms is `paper_residual`, a figure, not a criterion);
//! 3. pressure: the mean top-plate pressure over the accepted part of the
//!    run (the frame headers' top-plate force over the plane size, averaged
//!    over the accepted frames) within [`STEADY_PRESSURE_MISMATCH`] (5 %) of
//!    `P`; holds without a pressure servo (a fixed gap). Not the last servo
//!    window's `servo_mismatch` (the automatic start's test): over 10 000
//!    steps a gap fluctuation of 0.01 d̄ is already 39 % of `P = 2e-6` (γ_sc
//!    10, 8 × 8 d̄), so that figure is noise at the paper's pressures.

use super::bulk::{Bulk, Convergence};
use super::Steadiness;
use serde::Serialize;

/// Limit on the bulk `|R|/χ` rms of a steady run.
pub const STEADY_RESIDUAL_RMS: f64 = 0.1;
/// Limit on the relative mismatch of the mean top-plate pressure.
pub const STEADY_PRESSURE_MISMATCH: f64 = 0.05;

/// The paper's flow families, and `other` (module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// Plates, no gravity, the bottom plate moving.
    SimpleShear,
    /// Plates, gravity along −y, the bottom plate moving.
    ShearGravity,
    /// Plates at rest, gravity with an x component.
    Chute,
    /// Plates, gravity at an angle, the bottom plate moving.
    MovingPlate,
    /// Anything else (no plates, nothing driving the flow).
    Other,
}

impl Family {
    /// The family of a run with or without `plates`, gravity `g`, and a
    /// bottom plate that moved or not.
    pub fn classify(plates: bool, g: [f64; 3], bottom_moving: bool) -> Family {
        let no_gravity = g.iter().all(|&x| x == 0.0);
        let vertical = g[0] == 0.0 && g[2] == 0.0;
        match (plates, no_gravity, bottom_moving) {
            (false, _, _) => Family::Other,
            (true, true, true) => Family::SimpleShear,
            (true, true, false) => Family::Other,
            (true, false, true) if vertical => Family::ShearGravity,
            (true, false, true) => Family::MovingPlate,
            (true, false, false) if g[0] != 0.0 => Family::Chute,
            (true, false, false) => Family::Other,
        }
    }

    /// The kebab-case name (`simple-shear`, …).
    pub fn name(self) -> &'static str {
        match self {
            Family::SimpleShear => "simple-shear",
            Family::ShearGravity => "shear-gravity",
            Family::Chute => "chute",
            Family::MovingPlate => "moving-plate",
            Family::Other => "other",
        }
    }
}

/// One criterion of the verdict.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Criterion {
    /// Whether it holds.
    pub holds: bool,
    /// Its figure (none when it cannot be formed yet).
    pub value: Option<f64>,
    /// The limit the figure must stay under.
    pub limit: f64,
}

/// The steady-state verdict (module documentation).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SteadyState {
    /// All three criteria hold.
    pub holds: bool,
    /// Stationary by the drift test; value the largest `|z|`.
    pub stationary: Criterion,
    /// Bulk `|R + D^spin|/χ` rms.
    pub residual: Criterion,
    /// Bulk `|R|/χ` rms of the paper's budget (no spin flux): reported, not
    /// a criterion.
    pub paper_residual: Option<f64>,
    /// `|p̄/P − 1|` of the mean top-plate pressure over the accepted frames
    /// (value null and holding without a servo).
    pub pressure: Criterion,
    /// Whether there is a pressure servo.
    pub servo: bool,
    /// Why not, in words (none when it holds).
    pub why_not: Option<String>,
}

/// The verdict from the report's figures.
///
/// `pressure_mismatch` is `p̄/P − 1` of the mean top-plate pressure over the
/// accepted frames (`None` before a frame is accepted).
pub fn steady_state(
    c: &Convergence,
    bulk: &Bulk,
    steady: &Steadiness,
    pressure_mismatch: Option<f64>,
) -> SteadyState {
    let zs = [c.drift_mu, c.drift_t, c.drift_residual];
    let max_z = zs
        .iter()
        .map(|z| z.map(f64::abs))
        .collect::<Option<Vec<f64>>>()
        .and_then(|v| v.into_iter().reduce(f64::max));
    let stationary = Criterion {
        holds: c.stationary,
        value: max_z,
        limit: c.targets.drift_z,
    };
    let rms = bulk.closed_residual_ratio_rms.filter(|x| x.is_finite());
    let residual = Criterion {
        holds: rms.is_some_and(|x| x < STEADY_RESIDUAL_RMS),
        value: rms,
        limit: STEADY_RESIDUAL_RMS,
    };
    let mismatch = pressure_mismatch.filter(|x| x.is_finite()).map(f64::abs);
    let pressure = Criterion {
        holds: !steady.servo_active || mismatch.is_some_and(|m| m < STEADY_PRESSURE_MISMATCH),
        value: if steady.servo_active { mismatch } else { None },
        limit: STEADY_PRESSURE_MISMATCH,
    };
    let mut why = Vec::new();
    if !stationary.holds {
        why.push(match max_z {
            Some(z) => format!("drifting (largest |z| {z:.2} >= {})", c.targets.drift_z),
            None => "stationarity not tested yet (fewer than 64 accepted frames)".to_string(),
        });
    }
    if !residual.holds {
        why.push(match rms {
            Some(x) => format!("bulk |R + D_spin|/chi rms {x:.3} >= {STEADY_RESIDUAL_RMS}"),
            None => "no bulk |R + D_spin|/chi".to_string(),
        });
    }
    if !pressure.holds {
        why.push(match mismatch {
            Some(m) => format!(
                "top-plate pressure off P by {:.1} % (>= {:.0} %)",
                100.0 * m,
                100.0 * STEADY_PRESSURE_MISMATCH
            ),
            None => "no accepted frame yet".to_string(),
        });
    }
    SteadyState {
        holds: stationary.holds && residual.holds && pressure.holds,
        stationary,
        residual,
        paper_residual: bulk.residual_ratio_rms.filter(|x| x.is_finite()),
        pressure,
        servo: steady.servo_active,
        why_not: (!why.is_empty()).then(|| why.join("; ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_follow_the_table() {
        let down = [0.0, -1e-7, 0.0];
        let angled = [0.7e-8, -0.7e-8, 0.0];
        assert_eq!(Family::classify(true, [0.0; 3], true), Family::SimpleShear);
        assert_eq!(Family::classify(true, down, true), Family::ShearGravity);
        assert_eq!(Family::classify(true, angled, true), Family::MovingPlate);
        assert_eq!(Family::classify(true, angled, false), Family::Chute);
        assert_eq!(
            Family::classify(true, [1e-8, 0.0, 0.0], false),
            Family::Chute
        );
        assert_eq!(Family::classify(true, down, false), Family::Other);
        assert_eq!(Family::classify(false, down, true), Family::Other);
        assert_eq!(Family::classify(true, [0.0; 3], false), Family::Other);
        assert_eq!(
            serde_json::to_string(&Family::ShearGravity).unwrap(),
            "\"shear-gravity\""
        );
    }

    fn inputs(z: f64, rms: f64, mismatch: Option<f64>, servo: bool) -> SteadyState {
        let c = Convergence {
            drift_mu: Some(z),
            drift_t: Some(-0.5),
            drift_residual: Some(0.2),
            stationary: z.abs() < 3.0,
            targets: Default::default(),
            ..Default::default()
        };
        // The paper's residual, larger, is a figure only.
        let bulk = Bulk {
            residual_ratio_rms: Some(rms + 0.5),
            closed_residual_ratio_rms: Some(rms),
            ..Default::default()
        };
        let steady = Steadiness {
            imbalance_thermo: None,
            imbalance_frames: None,
            imbalance_ensemble: None,
            servo_mismatch: None,
            servo_settled: true,
            servo_active: servo,
            steady: true,
            steady_from_step: Some(0),
        };
        steady_state(&c, &bulk, &steady, mismatch)
    }

    #[test]
    fn each_criterion_with_its_figure() {
        let ok = inputs(1.0, 0.05, Some(-0.03), true);
        assert!(ok.holds && ok.why_not.is_none(), "{ok:?}");
        assert_eq!(ok.stationary.value, Some(1.0));
        assert_eq!(ok.pressure.value, Some(0.03));
        assert_eq!(ok.residual.value, Some(0.05));
        assert_eq!(ok.paper_residual, Some(0.55));
        // The chute: z = 9, rms 0.18, 89 % off P.
        let bad = inputs(9.0, 0.18, Some(0.89), true);
        assert!(!bad.holds && !bad.stationary.holds && !bad.residual.holds);
        assert!(!bad.pressure.holds);
        let why = bad.why_not.unwrap();
        for part in ["|z| 9.00", "rms 0.180", "89.0 %"] {
            assert!(why.contains(part), "{why}");
        }
        // No servo: the pressure criterion holds without a figure; a servo
        // before an accepted frame does not.
        let fixed = inputs(1.0, 0.05, None, false);
        assert!(fixed.holds && fixed.pressure.value.is_none());
        let early = inputs(1.0, 0.05, None, true);
        assert!(!early.holds);
        assert!(early.why_not.unwrap().contains("accepted frame"));
        // The limits are strict: 5 % off is not within 5 %.
        assert!(!inputs(1.0, 0.05, Some(0.05), true).holds);
        assert!(!inputs(1.0, 0.1, Some(0.0), true).holds);
    }
}
