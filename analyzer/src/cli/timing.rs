//! `live`/`replay --timing`: where the analysis's time went, printed at the
//! end of the run. Only a build with the analyzer's `timing` feature can
//! time (the ensemble's phase clock is compiled only there); without it
//! `--timing` is refused with a message saying how to build one, and
//! [`Timing`] has no value.

use crate::analysis::Analysis;
use crate::source::Frame;
use std::time::Instant;

#[cfg(not(feature = "timing"))]
pub(super) use off::Timing;

/// Refuses `--timing` in a build without the `timing` feature.
pub(super) fn check_flag(on: bool) -> anyhow::Result<()> {
    if on && !cfg!(feature = "timing") {
        anyhow::bail!(
            "--timing: this grainflow-analyze was built without the `timing` feature \
             (build it with `cargo build --release -p grainflow-analyzer --features timing`)"
        );
    }
    Ok(())
}

/// What a frame's timing starts with: the clock, and whether the
/// ensemble's phase clock was already on (it is turned on after the first
/// frame, which creates the ensemble).
#[derive(Clone, Copy, Debug)]
pub(super) struct FrameClock {
    #[cfg_attr(not(feature = "timing"), allow(dead_code))]
    t0: Instant,
    #[cfg_attr(not(feature = "timing"), allow(dead_code))]
    clocked: bool,
}

#[cfg(feature = "timing")]
/// What `--timing` sums. The ensemble's phase clock starts after the first
/// frame (which fixes the grid and creates the ensemble), so that frame is
/// not counted.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Timing {
    /// Frames timed.
    frames: u64,
    /// Their grain and contact records.
    grains: u64,
    contacts: u64,
    /// Seconds in `Analysis::frame` for those frames.
    frame_seconds: f64,
    /// Seconds building and writing reports and output files (every
    /// refresh and at the end).
    report_seconds: f64,
}

#[cfg(feature = "timing")]
impl Timing {
    /// The breakdown table, with the ensemble's phase times of the same
    /// frames.
    pub(super) fn table(&self, analysis: &Analysis) -> String {
        let phases = analysis.ensemble().and_then(|e| e.phase_times());
        use std::fmt::Write as _;
        let n = self.frames.max(1) as f64;
        let grains = self.grains as f64 / n;
        let contacts = self.contacts as f64 / n;
        let mut t = format!(
            "analysis timing: {} frames (the first frame, which fixes the grid, is not counted), {grains:.0} grain and {contacts:.0} contact records a frame\n",
            self.frames
        );
        t.push_str("| part | ms/frame | ns/grain record | share |\n|---|---|---|---|\n");
        let total = self.frame_seconds + self.report_seconds;
        let mut row = |name: &str, seconds: f64| {
            let _ = writeln!(
                t,
                "| {name} | {:.4} | {:.1} | {:.1} % |",
                1e3 * seconds / n,
                1e9 * seconds / n / grains.max(1.0),
                100.0 * seconds / total.max(f64::MIN_POSITIVE)
            );
        };
        let p = phases.unwrap_or_default();
        row("pre-pass (keys, sort, plane totals)", p.pre_pass);
        row("contact loop (force moments, dissipation)", p.contacts);
        row(
            "moment passes (weights, unit moments, accumulation)",
            p.moments,
        );
        row("rest of the coarse-graining (bin sums, run totals)", p.rest);
        let ensemble = p.total();
        row(
            "outside the coarse-graining (steady state, error-bar series, bulk values)",
            self.frame_seconds - ensemble,
        );
        row("reports and output files", self.report_seconds);
        row("total", total);
        t
    }

    /// `Some` when `--timing` is on.
    pub(super) fn from_flag(on: bool) -> Option<Self> {
        on.then(Timing::default)
    }

    /// Before `Analysis::frame`.
    pub(super) fn frame_start(&self, analysis: &Analysis) -> FrameClock {
        FrameClock {
            clocked: analysis
                .ensemble()
                .is_some_and(|e| e.phase_times().is_some()),
            t0: Instant::now(),
        }
    }

    /// After `Analysis::frame` of `f`: counts the frame if the phase clock
    /// was on, else turns it on.
    pub(super) fn frame_end(&mut self, clock: FrameClock, f: &Frame<'_>, analysis: &mut Analysis) {
        if clock.clocked {
            self.frames += 1;
            self.grains += f.grains.len() as u64;
            self.contacts += f.contacts.len() as u64;
            self.frame_seconds += clock.t0.elapsed().as_secs_f64();
        } else if let Some(e) = analysis.ensemble_mut() {
            e.set_phase_timing(true);
        }
    }

    /// Adds the time since `t` to the reports' time.
    pub(super) fn add_report(&mut self, t: Instant) {
        self.report_seconds += t.elapsed().as_secs_f64();
    }
}

/// The stand-in without the `timing` feature: no value exists
/// ([`check_flag`] refused `--timing`), so none of its methods runs.
#[cfg(not(feature = "timing"))]
mod off {
    use super::{Analysis, Frame, FrameClock, Instant};

    /// Never constructed.
    pub(in crate::cli) enum Timing {}

    impl Timing {
        /// Always `None` (`--timing` was refused).
        pub(in crate::cli) fn from_flag(_on: bool) -> Option<Self> {
            None
        }
        pub(in crate::cli) fn frame_start(&self, _: &Analysis) -> FrameClock {
            match *self {}
        }
        pub(in crate::cli) fn frame_end(&mut self, _: FrameClock, _: &Frame<'_>, _: &mut Analysis) {
            match *self {}
        }
        pub(in crate::cli) fn add_report(&mut self, _: Instant) {
            match *self {}
        }
        pub(in crate::cli) fn table(&self, _: &Analysis) -> String {
            match *self {}
        }
    }
}
