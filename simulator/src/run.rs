//! The run loop: steps a [`System`], writes thermo records, measures the
//! plate friction and bulk packing fraction, and produces the run summary.
//!
//! Summary fields (JSON): `steps`, `time`, `wall_seconds`, `threads`,
//! `grain_steps_per_second`, `energy.{initial, final, dissipated,
//! external_work, drift}` with
//! `drift = (final + dissipated − external_work − initial)/initial`, and for
//! cells `mu_plate` (mean bottom-plate x-force over mean top-plate y-force over
//! the second half of the run, every step), `top_pressure` (mean top-plate
//! y-force per unit cross-section over the second half, every step) and
//! `phi_bulk` (packing fraction of the middle half of the gap between the
//! plates' inner faces, exact grain–slab intersection volumes, averaged over
//! the thermo samples of the second half). "Second half" can be changed with
//! [`RunOptions::average_after`].

use crate::math::{Dim, Vect};
use crate::setup::Kind;
use crate::system::{StepError, System};
use grainflow_schemas::{ThermoRecord, SCHEMA_VERSION};
use serde::Serialize;
use std::io::{IsTerminal, Write};
use std::time::Instant;

/// One thermo record (schemas/README.md, Frame records): the record the simulator publishes
/// ([`ThermoRecord`], shared with the analyzer), written to the thermo file
/// as a JSON line by [`write_thermo_line`].
pub type Thermo = ThermoRecord;

/// Thermo record of the current state.
pub fn thermo<D: Dim>(s: &System<D>) -> Thermo {
    let st = s.stored();
    let c = s.cumulative;
    let vb = -s.drive.bottom_velocity;
    let wall_power =
        -(s.plates.bottom_force.get(0) * vb + s.plates.top_force.get(1) * s.plates.top_velocity);
    ThermoRecord {
        schema_version: SCHEMA_VERSION,
        dim: D::DIM as u32,
        step: s.step,
        time: s.time,
        kinetic: st.kinetic,
        rotational: st.rotational,
        gravitational: st.gravitational,
        normal_elastic: st.normal_elastic,
        tangential_elastic: st.tangential_elastic,
        stored: st.total(),
        dissipated_dashpot: c.dashpot,
        dissipated_friction: c.friction(),
        dissipated_slip: c.slip,
        dissipated_stiffness: c.stiffness,
        work_bottom: c.work_bottom,
        work_top: c.work_top,
        ledger: st.total() + c.dissipated() - c.external_work(),
        wall_power,
        dissipation_rate: s.last_step_dissipation().total() / s.dt(),
        plate_gap: s.plate_gap(),
        bottom_force: s.plates.bottom_force.to_array3(),
        top_force: s.plates.top_force.to_array3(),
        top_velocity: s.plates.top_velocity,
        contacts: s.contact_count(),
    }
}

/// A thermo record as the thermo file's JSON line: every field of the
/// record but its schema version and dimension, in the record's order, the
/// plate forces with the run's `dim` components.
struct ThermoLine<'a>(&'a ThermoRecord);

impl Serialize for ThermoLine<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let t = self.0;
        let d = (t.dim as usize).min(3);
        let mut m = s.serialize_struct("Thermo", 22)?;
        m.serialize_field("step", &t.step)?;
        m.serialize_field("time", &t.time)?;
        m.serialize_field("kinetic", &t.kinetic)?;
        m.serialize_field("rotational", &t.rotational)?;
        m.serialize_field("gravitational", &t.gravitational)?;
        m.serialize_field("normal_elastic", &t.normal_elastic)?;
        m.serialize_field("tangential_elastic", &t.tangential_elastic)?;
        m.serialize_field("stored", &t.stored)?;
        m.serialize_field("dissipated_dashpot", &t.dissipated_dashpot)?;
        m.serialize_field("dissipated_friction", &t.dissipated_friction)?;
        m.serialize_field("dissipated_slip", &t.dissipated_slip)?;
        m.serialize_field("dissipated_stiffness", &t.dissipated_stiffness)?;
        m.serialize_field("work_bottom", &t.work_bottom)?;
        m.serialize_field("work_top", &t.work_top)?;
        m.serialize_field("ledger", &t.ledger)?;
        m.serialize_field("wall_power", &t.wall_power)?;
        m.serialize_field("dissipation_rate", &t.dissipation_rate)?;
        m.serialize_field("plate_gap", &t.plate_gap)?;
        m.serialize_field("bottom_force", &t.bottom_force[..d])?;
        m.serialize_field("top_force", &t.top_force[..d])?;
        m.serialize_field("top_velocity", &t.top_velocity)?;
        m.serialize_field("contacts", &t.contacts)?;
        m.end()
    }
}

/// Energy part of the summary.
#[derive(Clone, Debug, Serialize)]
pub struct EnergySummary {
    /// Stored energy at the start.
    pub initial: f64,
    /// Stored energy at the end.
    pub r#final: f64,
    /// Dissipated over the run.
    pub dissipated: f64,
    /// External work over the run.
    pub external_work: f64,
    /// `(final + dissipated − external_work − initial)/initial`.
    pub drift: f64,
}

/// Run summary.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scene name.
    pub scene: String,
    /// Dimension.
    pub dim: usize,
    /// Steps run.
    pub steps: u64,
    /// True when an observer stopped the run before `opts.steps` (Ctrl-C).
    pub stopped_early: bool,
    /// Simulated time at the end.
    pub time: f64,
    /// Wall time of the stepping.
    pub wall_seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// Grains (free and plate).
    pub grains: usize,
    /// Free grains.
    pub free_grains: usize,
    /// Grain-steps per second (all grains).
    pub grain_steps_per_second: f64,
    /// Neighbour-list rebuilds.
    pub rebuilds: u64,
    /// Contacts at the end.
    pub contacts: u64,
    /// Energy ledger.
    pub energy: EnergySummary,
    /// Plate friction `⟨F_x,bottom⟩/⟨F_y,top⟩` over the second half.
    pub mu_plate: Option<f64>,
    /// Mean top-plate pressure over the second half.
    pub top_pressure: Option<f64>,
    /// Bulk packing fraction over the second half.
    pub phi_bulk: Option<f64>,
    /// Why the run failed (step and cause), when it did: the summary of a
    /// failed run covers the steps before the failure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

/// Run options.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Steps to run.
    pub steps: u64,
    /// Thermo cadence.
    pub thermo_every: u64,
    /// Progress bar on stderr.
    pub progress: bool,
    /// Steps (from the start of this run) after which `mu_plate`,
    /// `top_pressure` and `phi_bulk` are averaged; default: half of `steps`.
    pub average_after: Option<u64>,
    /// The blow-up guard on every thermo record (`None`: off): the run
    /// fails when the ledger's drift `(stored + dissipated − work −
    /// initial)`, over the larger of `|initial|`, `|dissipated|` and
    /// `|work|`, passes this, or when two grains overlap by more than
    /// [`crate::system::MAX_OVERLAP_FRACTION`] of the smaller diameter.
    pub max_drift: Option<f64>,
    /// A checkpoint every this many steps ([`Observer::checkpoint`]; 0:
    /// none).
    pub checkpoint_every: u64,
}

/// The run loop's own accumulators: with the system's state, what a
/// checkpoint holds so that a resumed run's thermo records and summary are
/// the uninterrupted run's.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct RunProgress {
    /// Step the run started at.
    pub start: u64,
    /// Step it ends at.
    pub end: u64,
    /// Step after which `mu_plate`, `top_pressure`, `phi_bulk` are averaged.
    pub half: u64,
    /// Stored energy at the start.
    pub initial: f64,
    /// Cumulative ledger terms at the start.
    pub c0: crate::ledger::Cumulative,
    /// Sum of the bottom-plate x-forces after `half`.
    pub fx: f64,
    /// Sum of the top-plate y-forces after `half`.
    pub fy: f64,
    /// Their number.
    pub nsamp: u64,
    /// Sum of the bulk packing fractions after `half`.
    pub phi: f64,
    /// Their number.
    pub nphi: u64,
    /// Inner faces of the plates at the start.
    pub faces: Option<(f64, f64)>,
    /// Top-plate displacement at the start.
    pub top0: f64,
    /// Wall time of the steps done before this process (a resumed run's
    /// summary adds its own).
    pub wall_seconds: f64,
}

impl RunProgress {
    /// The accumulators of a run of `opts.steps` steps starting now.
    pub fn start<D: Dim>(s: &System<D>, opts: &RunOptions) -> Self {
        RunProgress {
            start: s.step,
            end: s.step + opts.steps,
            half: s.step
                + opts
                    .average_after
                    .unwrap_or(opts.steps / 2)
                    .min(opts.steps.saturating_sub(1)),
            initial: s.stored().total(),
            c0: s.cumulative,
            fx: 0.0,
            fy: 0.0,
            nsamp: 0,
            phi: 0.0,
            nphi: 0,
            faces: inner_faces(s),
            top0: s.plates.top_displacement,
            wall_seconds: 0.0,
        }
    }
}

/// Default of [`RunOptions::max_drift`] for `grainflow-sim run`: a hundred
/// times the drift of the presets at their `dt` (at most 1e-4).
pub const DEFAULT_MAX_DRIFT: f64 = 1e-2;

/// The ledger's drift since a start of stored energy `initial`: `(stored +
/// dissipated − work − initial)` over the largest of `|initial|`,
/// `|dissipated|` and `|work|` (none while all three are 0). The run guard
/// and `check --dt-study` both judge it.
pub(crate) fn ledger_drift(stored: f64, initial: f64, dissipated: f64, work: f64) -> Option<f64> {
    let scale = initial.abs().max(dissipated.abs()).max(work.abs());
    (scale > 0.0).then(|| (stored + dissipated - work - initial) / scale)
}

/// The guard of [`RunOptions::max_drift`] on the current state, whose
/// stored energy (of its thermo record) is `stored`.
fn guard<D: Dim>(
    s: &System<D>,
    stored: f64,
    initial: f64,
    c0: &crate::system::Cumulative,
    limit: f64,
) -> Result<(), StepError> {
    let dissipated = s.cumulative.dissipated() - c0.dissipated();
    let work = s.cumulative.external_work() - c0.external_work();
    let drift = ledger_drift(stored, initial, dissipated, work);
    // A NaN drift fails too.
    if let Some(drift) = drift.filter(|d| d.abs() > limit || d.is_nan()) {
        return Err(StepError::Drift {
            step: s.step,
            drift,
            limit,
            stored,
            dissipated,
            work,
            initial,
        });
    }
    s.check_overlaps()
}

/// Packing fraction of free grains in the slab `y0 ≤ y ≤ y1` (exact intersection volumes).
pub fn slab_packing_fraction<D: Dim>(s: &System<D>, y0: f64, y1: f64) -> f64 {
    let cross: f64 = (0..D::DIM)
        .filter(|&k| k != 1)
        .map(|k| s.box_lengths.get(k))
        .product();
    let mut v = 0.0;
    for i in 0..s.len() {
        if s.kind[i] != Kind::Free {
            continue;
        }
        let r = s.radius[i];
        let yc = s.pos[i].get(1);
        let a = (y0 - yc).clamp(-r, r);
        let b = (y1 - yc).clamp(-r, r);
        if b <= a {
            continue;
        }
        // ∫ S(u) du with S the section area (3D) or chord (2D) at offset u.
        let prim = |u: f64| -> f64 {
            if D::DIM == 3 {
                std::f64::consts::PI * (r * r * u - u * u * u / 3.0)
            } else {
                u * (r * r - u * u).max(0.0).sqrt() + r * r * (u / r).clamp(-1.0, 1.0).asin()
            }
        };
        v += prim(b) - prim(a);
    }
    v / (cross * (y1 - y0))
}

fn inner_faces<D: Dim>(s: &System<D>) -> Option<(f64, f64)> {
    let mut bot = f64::NEG_INFINITY;
    let mut top = f64::INFINITY;
    for i in 0..s.len() {
        match s.kind[i] {
            Kind::BottomPlate => bot = bot.max(s.pos[i].get(1) + s.radius[i]),
            Kind::TopPlate => top = top.min(s.pos[i].get(1) - s.radius[i]),
            Kind::Free => {}
        }
    }
    (bot.is_finite() && top.is_finite()).then_some((bot, top))
}

/// Most steps a run advances between two calls of its observer
/// ([`Observer::quiet_steps`]).
pub const QUIET_BATCH: u64 = 32;

/// Steps of a run's progress line.
const PROGRESS_EVERY: u64 = 64;

/// What the run loop tells an observer (frame publishing, thermo output) and
/// what it lets the observer decide. Errors stop the run.
pub trait Observer<D: Dim> {
    /// Called before every step it does not declare quiet
    /// ([`Observer::quiet_steps`]); may switch per-contact records on for the
    /// step that precedes a frame ([`System::set_record`]).
    fn before_step(&mut self, _s: &mut System<D>) {}
    /// Called after every step that `before_step` was called for. `Ok(true)` stops the run cleanly (the summary
    /// reports the steps done).
    fn after_step(&mut self, _s: &System<D>) -> Result<bool, String> {
        Ok(false)
    }
    /// How many of the coming steps need neither [`Observer::before_step`]
    /// nor [`Observer::after_step`] (`0`: the next does). The run advances
    /// those steps in one batch ([`System::advance`]), at most
    /// [`QUIET_BATCH`] at a time, so a stop request that `after_step`
    /// reports is seen within that many steps.
    fn quiet_steps(&self, _s: &System<D>) -> u64 {
        0
    }
    /// Every thermo record (step 0, every `thermo_every` steps, the last step).
    fn thermo(&mut self, t: &Thermo) -> Result<(), String>;
    /// Every `checkpoint_every` steps (not at the run's last step), after
    /// that step's thermo record: the state and the run's accumulators to
    /// save. An error stops the run.
    fn checkpoint(&mut self, _s: &System<D>, _p: &RunProgress) -> Result<(), String> {
        Ok(())
    }
}

struct ThermoFn<F>(F);

impl<D: Dim, F: FnMut(&Thermo) -> std::io::Result<()>> Observer<D> for ThermoFn<F> {
    fn quiet_steps(&self, _s: &System<D>) -> u64 {
        u64::MAX
    }
    fn thermo(&mut self, t: &Thermo) -> Result<(), String> {
        (self.0)(t).map_err(|e| format!("writing thermo output: {e}"))
    }
}

/// Runs `opts.steps` steps, calling `on_thermo` with every thermo record
/// (including step 0 and the last step).
pub fn run<D: Dim>(
    s: &mut System<D>,
    scene: &str,
    opts: &RunOptions,
    on_thermo: impl FnMut(&Thermo) -> std::io::Result<()>,
) -> Result<Summary, RunError> {
    run_observed(s, scene, opts, &mut ThermoFn(on_thermo)).map_err(|f| f.error)
}

/// Runs up to `opts.steps` steps with an [`Observer`].
pub fn run_observed<D: Dim>(
    s: &mut System<D>,
    scene: &str,
    opts: &RunOptions,
    obs: &mut impl Observer<D>,
) -> Result<Summary, RunFailed> {
    let p = RunProgress::start(s, opts);
    let failure = obs.thermo(&thermo(s)).err().map(RunError::Output);
    run_from(s, scene, opts, obs, p, failure)
}

/// Continues a run from a checkpoint: `s` restored ([`System::restore`])
/// and `p` its accumulators (`p.end` the step it ends at). The step the
/// checkpoint was taken at has had its thermo record: the first record is
/// the next one due.
pub fn run_resumed<D: Dim>(
    s: &mut System<D>,
    scene: &str,
    opts: &RunOptions,
    obs: &mut impl Observer<D>,
    p: RunProgress,
) -> Result<Summary, RunFailed> {
    run_from(s, scene, opts, obs, p, None)
}

fn run_from<D: Dim>(
    s: &mut System<D>,
    scene: &str,
    opts: &RunOptions,
    obs: &mut impl Observer<D>,
    mut p: RunProgress,
    mut failure: Option<RunError>,
) -> Result<Summary, RunFailed> {
    let initial = p.initial;
    let c0 = p.c0;
    let start = s.step;
    let mut stopped = false;
    let (half, end) = (p.half, p.end);
    let steps = end.saturating_sub(start);
    let cross: f64 = (0..D::DIM)
        .filter(|&k| k != 1)
        .map(|k| s.box_lengths.get(k))
        .product();
    let faces = p.faces;
    let top0 = p.top0;
    let _run = tracing::info_span!("run", scene, steps).entered();
    let tty = std::io::stderr().is_terminal();
    // The progress bar: on a terminal only (elsewhere, a plain line per tenth
    // of the run), never with `progress` off.
    let bar = (opts.progress && tty).then(|| {
        let b = indicatif::ProgressBar::with_draw_target(
            Some(steps),
            indicatif::ProgressDrawTarget::stderr(),
        );
        b.set_style(
            indicatif::ProgressStyle::with_template("[{bar:30}] {percent:>3}% step {wide_msg}")
                .expect("a valid template")
                .progress_chars("= "),
        );
        b
    });
    let t0 = Instant::now();
    let mut t_mark = t0;
    let mut last_print = t0;
    let mut last_decile = 0;
    let n = s.len() as f64;
    // The next step at or after `k` that a cadence of `every` steps marks
    // (`every = 0`: none).
    let next = |k: u64, every: u64| match every {
        0 => u64::MAX,
        e => k.div_ceil(e) * e,
    };
    while s.step < end && !stopped && failure.is_none() {
        // The steps before the next one with anything to do (a thermo
        // record, a checkpoint, a progress line, the end, the observer's
        // own), in one batch.
        let k = s.step + 1;
        let event = [
            end,
            next(k, opts.thermo_every.max(1)),
            next(k, opts.checkpoint_every),
            if opts.progress {
                next(k, PROGRESS_EVERY)
            } else {
                u64::MAX
            },
        ]
        .into_iter()
        .min()
        .unwrap_or(end);
        let quiet = (event - k).min(obs.quiet_steps(s)).min(QUIET_BATCH);
        if quiet > 0 {
            let plates = s.plates.present;
            let (fx, fy, nsamp) = (&mut p.fx, &mut p.fy, &mut p.nsamp);
            let r = s.advance(quiet, |s| {
                if s.step > half && plates {
                    *fx += s.plates.bottom_force.get(0);
                    *fy += s.plates.top_force.get(1);
                    *nsamp += 1;
                }
            });
            if let Err(e) = r {
                failure = Some(RunError::Step(e));
                break;
            }
        }
        obs.before_step(s);
        if let Err(e) = s.step() {
            failure = Some(RunError::Step(e));
            break;
        }
        match obs.after_step(s) {
            Ok(stop) => stopped = stop,
            Err(e) => {
                failure = Some(RunError::Output(e));
                // The thermo record of the failing step (an observer whose
                // publishing failed writes its files only).
                let _ = obs.thermo(&thermo(s));
                break;
            }
        }
        if s.step > half && s.plates.present {
            p.fx += s.plates.bottom_force.get(0);
            p.fy += s.plates.top_force.get(1);
            p.nsamp += 1;
        }
        let th = s.step.is_multiple_of(opts.thermo_every.max(1)) || s.step == end || stopped;
        if th {
            // One thermo record per thermo step: the guard reads its stored
            // energy, the observer gets it whether the guard passes or not.
            let record = thermo(s);
            if let Some(limit) = opts.max_drift {
                if let Err(e) = guard(s, record.stored, initial, &c0, limit) {
                    failure = Some(RunError::Step(e));
                    let _ = obs.thermo(&record);
                    break;
                }
            }
            if let Err(e) = obs.thermo(&record) {
                failure = Some(RunError::Output(e));
                break;
            }
            if s.step > half {
                if let Some((b, t)) = faces {
                    let (b, t) = (b, t + s.plates.top_displacement - top0);
                    let q = 0.25 * (t - b);
                    p.phi += slab_packing_fraction(s, b + q, t - q);
                    p.nphi += 1;
                }
            }
        }
        if opts.checkpoint_every > 0 && s.step.is_multiple_of(opts.checkpoint_every) && s.step < end
        {
            p.wall_seconds += t_mark.elapsed().as_secs_f64();
            t_mark = Instant::now();
            if let Err(e) = obs.checkpoint(s, &p) {
                failure = Some(RunError::Output(e));
                break;
            }
        }
        if opts.progress && s.step.is_multiple_of(PROGRESS_EVERY) {
            let now = Instant::now();
            let done = s.step - start;
            let frac = done as f64 / steps.max(1) as f64;
            let el = now.duration_since(t0).as_secs_f64();
            let rate = done as f64 * n / el.max(1e-9);
            let eta = el / frac.max(1e-9) - el;
            let decile = (frac * 10.0) as u64;
            if let Some(bar) = &bar {
                if now.duration_since(last_print).as_secs_f64() > 0.25 {
                    bar.set_position(done);
                    bar.set_message(format!(
                        "{}/{}  {:.0} steps/s  {:.2e} grain-steps/s  ETA {:.0}s",
                        s.step,
                        end,
                        rate / n,
                        rate,
                        eta
                    ));
                    last_print = now;
                }
            } else if !tty && decile > last_decile {
                tracing::info!(
                    "{:3.0}% step {}/{}  {:.0} steps/s  {:.2e} grain-steps/s  ETA {:.0}s",
                    100.0 * frac,
                    s.step,
                    end,
                    rate / n,
                    rate,
                    eta
                );
                last_decile = decile;
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    p.wall_seconds += t_mark.elapsed().as_secs_f64();
    if let Some(bar) = bar {
        let done = s.step - start;
        let rate = done as f64 * n / wall.max(1e-9);
        bar.set_position(done);
        bar.set_message(format!(
            "{}/{}  {:.0} steps/s  {:.2e} grain-steps/s",
            s.step,
            end,
            rate / n,
            rate
        ));
        bar.finish();
    }
    let fin = s.stored().total();
    let dissipated = s.cumulative.dissipated() - c0.dissipated();
    let work = s.cumulative.external_work() - c0.external_work();
    let drift = (fin + dissipated - work - initial) / initial;
    // Steps of the whole run (a resumed run counts from its first start);
    // the rate is this process's.
    let done = s.step - p.start;
    let rate_steps = s.step - start;
    let summary = Summary {
        scene: scene.to_string(),
        dim: D::DIM,
        steps: done,
        stopped_early: stopped,
        time: s.time,
        wall_seconds: p.wall_seconds,
        threads: s.threads(),
        grains: s.len(),
        free_grains: s.free_count(),
        grain_steps_per_second: rate_steps as f64 * n / wall.max(1e-12),
        rebuilds: s.rebuilds,
        contacts: s.contact_count(),
        energy: EnergySummary {
            initial,
            r#final: fin,
            dissipated,
            external_work: work,
            drift,
        },
        mu_plate: (p.nsamp > 0 && p.fy != 0.0).then(|| p.fx / p.fy),
        top_pressure: (p.nsamp > 0).then(|| p.fy / p.nsamp as f64 / cross),
        phi_bulk: (p.nphi > 0).then(|| p.phi / p.nphi as f64),
        failure: failure.as_ref().map(|e| format!("step {}: {e}", s.step)),
    };
    match failure {
        None => Ok(summary),
        Some(error) => Err(RunFailed {
            error,
            summary: Box::new(summary),
        }),
    }
}

/// A run that failed, with the summary of its steps before the failure
/// (its `failure` set), so that the caller can still write it.
#[derive(Debug, thiserror::Error)]
#[error("{error}")]
pub struct RunFailed {
    /// What failed.
    #[source]
    pub error: RunError,
    /// The summary up to the failure.
    pub summary: Box<Summary>,
}

/// A failed run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Numerical failure.
    #[error(transparent)]
    Step(StepError),
    /// An observer (thermo output, frame publishing) failed.
    #[error("{0}")]
    Output(String),
}

/// Final state of every grain, for `--final-state`.
#[derive(Clone, Debug, Serialize)]
pub struct GrainState {
    /// Id.
    pub id: u32,
    /// Kind.
    pub kind: Kind,
    /// Diameter.
    pub diameter: f64,
    /// Position (wrapped into the box on periodic axes).
    pub position: Vec<f64>,
    /// Velocity.
    pub velocity: Vec<f64>,
    /// Angular velocity (1 entry in 2D).
    pub angular_velocity: Vec<f64>,
}

/// Final states sorted by id.
pub fn final_state<D: Dim>(s: &System<D>) -> Vec<GrainState> {
    let mut v: Vec<GrainState> = (0..s.len())
        .map(|i| {
            let mut x = s.pos[i];
            for k in 0..D::DIM {
                if s.periodic[k] {
                    x.set(k, x.get(k).rem_euclid(s.box_lengths.get(k)));
                }
            }
            GrainState {
                id: s.id[i],
                kind: s.kind[i],
                diameter: 2.0 * s.radius[i],
                position: x.to_vec(),
                velocity: s.vel[i].to_vec(),
                angular_velocity: s.omega[i].to_vec(),
            }
        })
        .collect();
    v.sort_by_key(|g| g.id);
    v
}

/// Writes thermo records as JSON lines.
pub fn write_thermo_line(w: &mut impl Write, t: &Thermo) -> std::io::Result<()> {
    serde_json::to_writer(&mut *w, &ThermoLine(t)).map_err(std::io::Error::other)?;
    w.write_all(b"\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thermo_line_has_the_documented_keys_in_order_and_dim_force_components() {
        // The keys of the README's thermo list, in its order; the plate
        // forces with the record's `dim` components (2D: the third, 0 in the
        // record, is not written); no schema version or dimension.
        let keys = [
            "step",
            "time",
            "kinetic",
            "rotational",
            "gravitational",
            "normal_elastic",
            "tangential_elastic",
            "stored",
            "dissipated_dashpot",
            "dissipated_friction",
            "dissipated_slip",
            "dissipated_stiffness",
            "work_bottom",
            "work_top",
            "ledger",
            "wall_power",
            "dissipation_rate",
            "plate_gap",
            "bottom_force",
            "top_force",
            "top_velocity",
            "contacts",
        ];
        for dim in [2u32, 3] {
            let t = ThermoRecord {
                dim,
                step: 7,
                kinetic: 0.25,
                bottom_force: [1.0, 2.0, 3.0],
                top_force: [4.0, 5.0, 6.0],
                contacts: 9,
                ..Default::default()
            };
            let mut line = Vec::new();
            write_thermo_line(&mut line, &t).unwrap();
            let line = String::from_utf8(line).unwrap();
            assert!(line.ends_with("}\n"), "{line}");
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            let obj = v.as_object().unwrap();
            assert_eq!(obj.len(), keys.len(), "{line}");
            let mut last = 0;
            for k in keys {
                let at = line
                    .find(&format!("\"{k}\":"))
                    .unwrap_or_else(|| panic!("{k}: {line}"));
                assert!(at >= last, "{k} out of order: {line}");
                last = at;
            }
            let d = dim as usize;
            assert_eq!(v["bottom_force"], serde_json::json!([1.0, 2.0, 3.0][..d]));
            assert_eq!(v["top_force"], serde_json::json!([4.0, 5.0, 6.0][..d]));
            assert_eq!(v["step"], 7);
            assert_eq!(v["kinetic"], 0.25);
            assert_eq!(v["contacts"], 9);
        }
    }
}
