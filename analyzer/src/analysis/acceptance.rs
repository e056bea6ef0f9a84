//! Which frames enter the ensemble: the start policy, the two steady-state
//! detectors of analyzer/README.md, Steady state (thermo ledger and frame profiles) and the
//! servo-settling test, latched once the first frame is accepted (see the
//! [`crate::analysis`] documentation for the policy and why).

use crate::cg::{BinProfile, Grid};
use crate::source::Frame;
use crate::stats::steady::{ServoSettling, SteadyDetector, DEFAULT_WINDOW_STEPS};
use serde::Serialize;

/// When frames start to enter the ensemble.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartPolicy {
    /// Once the flow is steady (analyzer/README.md, Steady state).
    #[default]
    Auto,
    /// From this simulation step on.
    Step(u64),
    /// From this frame index on.
    Frame(u64),
}

impl std::str::FromStr for StartPolicy {
    type Err = String;

    /// `auto`, `step:N` or `frame:N`; the error says what is accepted.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: use auto, step:N or frame:N");
        let n = |n: &str| n.parse::<u64>().map_err(|_| bad());
        if s == "auto" {
            Ok(StartPolicy::Auto)
        } else if let Some(x) = s.strip_prefix("step:") {
            Ok(StartPolicy::Step(n(x)?))
        } else if let Some(x) = s.strip_prefix("frame:") {
            Ok(StartPolicy::Frame(n(x)?))
        } else {
            Err(bad())
        }
    }
}

/// Steady-state figures (analyzer/README.md, Steady state).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Steadiness {
    /// `Ė` of the thermo ledger over the detector window.
    pub imbalance_thermo: Option<f64>,
    /// `Ė` of the frames' profiles over the detector window.
    pub imbalance_frames: Option<f64>,
    /// `Ė` of the ensemble profiles (bins inside the gap).
    pub imbalance_ensemble: Option<f64>,
    /// Relative mismatch of the mean top-plate pressure over the servo
    /// window (`None` without a servo or before a full window).
    pub servo_mismatch: Option<f64>,
    /// Whether the servo has settled (true without a servo).
    pub servo_settled: bool,
    /// Whether there is a pressure servo (plates, a target pressure, a
    /// moving top plate).
    pub servo_active: bool,
    /// Whether frames are being accepted.
    pub steady: bool,
    /// Step of the first accepted frame.
    pub steady_from_step: Option<u64>,
}

/// The acceptance decision and the detectors behind it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(super) struct Acceptance {
    start: StartPolicy,
    /// On the thermo records: wall and gravity power against dissipation.
    pub(super) thermo_steady: SteadyDetector,
    /// On the frames' profiles: `∫P dy` against `∫χ dy`.
    frame_steady: SteadyDetector,
    servo: ServoSettling,
    /// Latched: once a frame was accepted, every later one is.
    accepting: bool,
    steady_from_step: Option<u64>,
}

impl Acceptance {
    /// The policy `start`, the detectors' threshold on `|Ė|` and the servo
    /// test's window (steps) and tolerance.
    pub(super) fn new(
        start: StartPolicy,
        steady_threshold: f64,
        servo_window_steps: u64,
        servo_tolerance: f64,
    ) -> Self {
        let steady = || SteadyDetector::new(DEFAULT_WINDOW_STEPS, steady_threshold);
        Self {
            start,
            thermo_steady: steady(),
            frame_steady: steady(),
            servo: ServoSettling::new(servo_window_steps, servo_tolerance),
            accepting: false,
            steady_from_step: None,
        }
    }

    /// Whether `frame` enters the ensemble, as of the data received before
    /// it; `thermo_seen`: whether any thermo record arrived.
    pub(super) fn accepts(&self, frame: &Frame<'_>, thermo_seen: bool) -> bool {
        match self.start {
            StartPolicy::Step(n) => frame.header.step >= n,
            StartPolicy::Frame(n) => frame.header.frame_index >= n,
            StartPolicy::Auto => {
                self.accepting || (self.energy_steady(thermo_seen) && self.servo.is_settled())
            }
        }
    }

    /// analyzer/README.md, Steady state on the data so far: the thermo-based detector when any
    /// thermo record arrived, else the profile-based one.
    fn energy_steady(&self, thermo_seen: bool) -> bool {
        if thermo_seen {
            self.thermo_steady.is_steady()
        } else {
            self.frame_steady.is_steady()
        }
    }

    /// Feeds a frame's own profile (its imbalance, bins inside the gap) and
    /// its header (the servo test) to the detectors.
    pub(super) fn observe_frame(&mut self, frame: &Frame<'_>, profile: &[BinProfile], grid: &Grid) {
        let area_s = grid.plane_size * grid.bin_spacing;
        let (mut p_int, mut chi_int) = (0.0, 0.0);
        for b in profile.iter().filter(|b| b.inside_gap) {
            p_int += b.production.get().unwrap_or(0.0) * area_s;
            chi_int += b.dissipation * area_s;
        }
        self.frame_steady.push(frame.header.step, p_int, chi_int);
        let h = frame.header;
        self.servo.push(
            h.step,
            h.time,
            h.plate_gap,
            h.top_force[1],
            h.top_velocity[1],
            h.pressure * grid.plane_size,
        );
    }

    /// Feeds one thermo interval's power put in (plates and gravity) and
    /// dissipation rate to the thermo detector.
    pub(super) fn observe_thermo(&mut self, step: u64, power_in: f64, dissipation: f64) {
        self.thermo_steady.push(step, power_in, dissipation);
    }

    /// Latches acceptance at an accepted frame of step `step`.
    pub(super) fn latch(&mut self, step: u64) {
        if !self.accepting {
            self.accepting = true;
            self.steady_from_step = Some(step);
        }
    }

    /// Whether frames are being accepted.
    pub(super) fn is_accepting(&self) -> bool {
        self.accepting
    }

    /// The figures reported, with the ensemble profiles' imbalance.
    pub(super) fn steadiness(&self, imbalance_ensemble: Option<f64>) -> Steadiness {
        Steadiness {
            imbalance_thermo: self.thermo_steady.imbalance(),
            imbalance_frames: self.frame_steady.imbalance(),
            imbalance_ensemble,
            servo_mismatch: self.servo.mismatch(),
            servo_settled: self.servo.is_settled(),
            servo_active: self.servo.active(),
            steady: self.accepting,
            steady_from_step: self.steady_from_step,
        }
    }
}
