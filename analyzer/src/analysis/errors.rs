//! Per-bin error bars (the `*_se` of the profiles): blocking errors of the
//! accepted frames' own bin values, and delta-method errors of the ratios
//! from their inputs blocked together (see the [`crate::analysis`]
//! documentation for the method and its limits).

use crate::cg::BinProfile;
use crate::stats::block::{BlockAverager, BlockCovariance, Deferred, Samples};
use serde::Serialize;

/// Standard errors of one bin (block averages of the frame values).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct BinErrors {
    /// Of `φ`.
    pub packing_fraction: Option<f64>,
    /// Of `⟨u⟩` (three components).
    pub velocity: [Option<f64>; 3],
    /// Of `T`.
    pub granular_temperature: Option<f64>,
    /// Of `p`.
    pub pressure: Option<f64>,
    /// Of `σ` (nine components, row-major like the stress).
    pub stress: [Option<f64>; 9],
    /// Of `σ^con`.
    pub contact_stress: [Option<f64>; 9],
    /// Of `σ^kin`.
    pub kinetic_stress: [Option<f64>; 9],
    /// Of `q_y`.
    pub energy_flux: Option<f64>,
    /// Of the contact part of `q_y`.
    pub energy_flux_contact: Option<f64>,
    /// Of the kinetic part of `q_y`.
    pub energy_flux_kinetic: Option<f64>,
    /// Of `⟨ω⟩` (three components).
    pub spin: [Option<f64>; 3],
    /// Of `q^spin_y`.
    pub energy_flux_spin: Option<f64>,
    /// Of `ρ`.
    pub grain_density: Option<f64>,
    /// Of `γ̇`.
    pub shear_rate: Option<f64>,
    /// Of `dT/dy`.
    pub temperature_derivative: Option<f64>,
    /// Of `χ`.
    pub dissipation: Option<f64>,
    /// Of `μ`.
    pub friction: Option<f64>,
    /// Of `P`.
    pub production: Option<f64>,
    /// Of `D`.
    pub diffusion: Option<f64>,
    /// Of `R`.
    pub residual: Option<f64>,
    /// Of `D^spin`.
    pub spin_diffusion: Option<f64>,
    /// Of `R + D^spin`.
    pub residual_closed: Option<f64>,
    /// Of `α = D/χ`.
    pub relative_diffusion: Option<f64>,
    /// Of `κ`.
    pub conductivity: Option<f64>,
    /// Of `I`.
    pub inertial_number: Option<f64>,
    /// Of `Θ`.
    pub scaled_temperature: Option<f64>,
    /// Of `g d̄/√T`.
    pub fluidity_scaled: Option<f64>,
    /// Of `𝒳`.
    pub dissipation_scaled: Option<f64>,
    /// Of `𝒦`.
    pub conductivity_scaled: Option<f64>,
    /// Of `|dT/dy| d̄/T`.
    pub temperature_gradient_ratio: Option<f64>,
}

impl BinErrors {
    /// The errors with none where the bin's value is undefined (an error
    /// bar belongs to a number; the value's `null` and reason say why there
    /// is none). Applied once, where a report's errors are assembled, so
    /// report.json and profiles.json agree.
    pub fn only_where_defined(mut self, b: &BinProfile) -> Self {
        let keep = |e: &mut Option<f64>, v: crate::cg::Value| {
            if v.get().is_none() {
                *e = None;
            }
        };
        keep(&mut self.grain_density, b.grain_density);
        for (e, &v) in self.velocity.iter_mut().zip(&b.velocity) {
            keep(e, v);
        }
        keep(&mut self.granular_temperature, b.granular_temperature);
        keep(&mut self.shear_rate, b.shear_rate);
        keep(&mut self.temperature_derivative, b.temperature_derivative);
        keep(&mut self.production, b.production);
        keep(&mut self.diffusion, b.diffusion);
        keep(&mut self.residual, b.residual);
        for (e, &v) in self.spin.iter_mut().zip(&b.spin) {
            keep(e, v);
        }
        keep(&mut self.spin_diffusion, b.spin_diffusion);
        keep(&mut self.residual_closed, b.residual_closed);
        keep(&mut self.relative_diffusion, b.relative_diffusion);
        keep(&mut self.conductivity, b.conductivity);
        keep(&mut self.friction, b.friction);
        keep(&mut self.inertial_number, b.inertial_number);
        keep(&mut self.scaled_temperature, b.scaled_temperature);
        keep(&mut self.fluidity_scaled, b.fluidity_scaled);
        keep(&mut self.dissipation_scaled, b.dissipation_scaled);
        keep(&mut self.conductivity_scaled, b.conductivity_scaled);
        keep(
            &mut self.temperature_gradient_ratio,
            b.temperature_gradient_ratio,
        );
        self
    }
}

/// Per-bin series block-averaged one by one, at these offsets: φ, u (3), T,
/// p, σ (9), σ^con (9), σ^kin (9), q_y, its contact and kinetic parts, χ, P,
/// D, R, ⟨ω⟩ (3), q^spin_y, D^spin, R + D^spin.
const S_PHI: usize = 0;
const S_VELOCITY: usize = 1;
const S_TEMPERATURE: usize = 4;
const S_PRESSURE: usize = 5;
const S_STRESS: usize = 6;
const S_CONTACT: usize = 15;
const S_KINETIC: usize = 24;
const S_FLUX: usize = 33;
const S_FLUX_CONTACT: usize = 34;
const S_FLUX_KINETIC: usize = 35;
const S_DISSIPATION: usize = 36;
const S_PRODUCTION: usize = 37;
const S_DIFFUSION: usize = 38;
const S_RESIDUAL: usize = 39;
const S_SPIN: usize = 40;
const S_FLUX_SPIN: usize = 43;
const S_SPIN_DIFFUSION: usize = 44;
const S_RESIDUAL_CLOSED: usize = 45;
const BIN_SERIES: usize = 46;

/// The inputs of the derived ratios, blocked together per bin
/// ([`BlockCovariance`]), in this order.
#[derive(Clone, Copy)]
enum Input {
    Flux,
    TemperatureDerivative,
    Temperature,
    Pressure,
    Dissipation,
    Diffusion,
    ShearRate,
    StressXy,
    Density,
}
const INPUTS: usize = 9;

/// The inputs of a bin profile, when all are defined. `local`: only those
/// of the bin itself (the derivatives `dT/dy`, `D`, `γ̇`, undefined next to
/// empty bins, are set to 0), for the ratios that do not need them.
fn inputs(b: &BinProfile, local: bool) -> Option<[f64; INPUTS]> {
    let derivative = |v: crate::cg::Value| if local { Some(0.0) } else { v.get() };
    Some([
        b.energy_flux,
        derivative(b.temperature_derivative)?,
        b.granular_temperature.get()?,
        b.pressure,
        b.dissipation,
        derivative(b.diffusion)?,
        derivative(b.shear_rate)?,
        b.stress[1],
        b.grain_density.get()?,
    ])
}

/// `c Π x_i^{e_i}` over the inputs; its gradient at `x`,
/// `∂/∂x_i = c e_i x_i^{e_i − 1} Π_{j≠i} x_j^{e_j}` (no division by a zero
/// numerator).
fn power_gradient(x: &[f64; INPUTS], c: f64, powers: &[(Input, f64)]) -> [f64; INPUTS] {
    let mut g = [0.0; INPUTS];
    for (i, &(vi, ei)) in powers.iter().enumerate() {
        let mut d = c * ei * x[vi as usize].powf(ei - 1.0);
        for (j, &(vj, ej)) in powers.iter().enumerate() {
            if j != i {
                d *= x[vj as usize].powf(ej);
            }
        }
        g[vi as usize] = d;
    }
    g
}

/// What [`BinSeries::snapshot`] keeps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub(super) struct BinSeriesState {
    values: Vec<Vec<BlockAverager>>,
    inputs: Vec<(BlockCovariance<INPUTS>, BlockCovariance<INPUTS>)>,
}

/// The accepted frames' per-bin series: the bins' values and the inputs
/// of their derived values (of all frames, and of the frames where the bin
/// is inside the gap), added in bursts of [`crate::stats::block::DEFER`]
/// frames.
#[derive(Debug, Default)]
pub(super) struct BinSeries {
    values: Deferred<[BlockAverager; BIN_SERIES]>,
    inputs: Deferred<(BlockCovariance<INPUTS>, BlockCovariance<INPUTS>)>,
}

impl BinSeries {
    /// Empty series for `n_bins` bins.
    pub(super) fn new(n_bins: usize) -> Self {
        Self {
            values: Deferred::new(vec![std::array::from_fn(|_| BlockAverager::new()); n_bins]),
            inputs: Deferred::new(vec![
                (BlockCovariance::new(), BlockCovariance::new());
                n_bins
            ]),
        }
    }

    /// The series with every sample pushed so far added (a checkpoint's
    /// part: samples held back are added in the order they came, so the
    /// results are those of the series that keeps holding them, to the bit).
    pub(super) fn snapshot(&self) -> BinSeriesState {
        BinSeriesState {
            values: self.values.current().iter().map(|a| a.to_vec()).collect(),
            inputs: self.inputs.current().into_owned(),
        }
    }

    /// The series of a [`snapshot`](Self::snapshot).
    ///
    /// # Errors
    /// A bin of the snapshot holds another number of series (a damaged
    /// state), or the two parts disagree on the bins.
    pub(super) fn restore(state: BinSeriesState) -> Result<Self, String> {
        if state.values.len() != state.inputs.len() {
            return Err(format!(
                "bin series: {} bins of values, {} of inputs",
                state.values.len(),
                state.inputs.len()
            ));
        }
        let values = state
            .values
            .into_iter()
            .map(|v| {
                let n = v.len();
                <[BlockAverager; BIN_SERIES]>::try_from(v)
                    .map_err(|_| format!("bin series: {n} series in a bin, not {BIN_SERIES}"))
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(Self {
            values: Deferred::new(values),
            inputs: Deferred::new(state.inputs),
        })
    }

    /// Adds an accepted frame's own profile.
    pub(super) fn push(&mut self, profile: &[BinProfile]) {
        self.inputs
            .push(profile.iter().map(|b| (inputs(b, false), inputs(b, true))));
        self.values.push(profile.iter().map(|b| {
            let mut values = [None; BIN_SERIES];
            values[S_PHI] = Some(b.packing_fraction);
            for i in 0..3 {
                values[S_VELOCITY + i] = b.velocity[i].get();
            }
            values[S_TEMPERATURE] = b.granular_temperature.get();
            values[S_PRESSURE] = Some(b.pressure);
            for i in 0..9 {
                values[S_STRESS + i] = Some(b.stress[i]);
                values[S_CONTACT + i] = Some(b.contact_stress[i]);
                values[S_KINETIC + i] = Some(b.kinetic_stress[i]);
            }
            values[S_FLUX] = Some(b.energy_flux);
            values[S_FLUX_CONTACT] = Some(b.energy_flux_contact);
            values[S_FLUX_KINETIC] = Some(b.energy_flux_kinetic);
            values[S_DISSIPATION] = Some(b.dissipation);
            values[S_PRODUCTION] = b.production.get();
            values[S_DIFFUSION] = b.diffusion.get();
            values[S_RESIDUAL] = b.residual.get();
            for i in 0..3 {
                values[S_SPIN + i] = b.spin[i].get();
            }
            values[S_FLUX_SPIN] = Some(b.energy_flux_spin);
            values[S_SPIN_DIFFUSION] = b.spin_diffusion.get();
            values[S_RESIDUAL_CLOSED] = b.residual_closed.get();
            Samples::new(values)
        }));
    }

    /// Adds the held frames to the series (see [`Deferred::settle`]), so
    /// that [`errors`](Self::errors) reads them without a copy.
    pub(super) fn settle(&mut self) {
        self.values.settle();
        self.inputs.settle();
    }

    /// The errors of the ensemble `profile` (mean diameter `d`), bin by
    /// bin, none where a value is undefined.
    pub(super) fn errors(&self, profile: &[BinProfile], d: f64) -> Vec<BinErrors> {
        let (series, inputs) = (self.values.current(), self.inputs.current());
        series
            .iter()
            .zip(inputs.iter())
            .zip(profile)
            .map(|((s, (all, local)), b)| {
                let mut e = derived_errors(b, all, local, d);
                e.packing_fraction = s[S_PHI].std_error();
                for i in 0..3 {
                    e.velocity[i] = s[S_VELOCITY + i].std_error();
                }
                e.granular_temperature = s[S_TEMPERATURE].std_error();
                e.pressure = s[S_PRESSURE].std_error();
                for i in 0..9 {
                    e.stress[i] = s[S_STRESS + i].std_error();
                    e.contact_stress[i] = s[S_CONTACT + i].std_error();
                    e.kinetic_stress[i] = s[S_KINETIC + i].std_error();
                }
                e.energy_flux = s[S_FLUX].std_error();
                e.energy_flux_contact = s[S_FLUX_CONTACT].std_error();
                e.energy_flux_kinetic = s[S_FLUX_KINETIC].std_error();
                e.dissipation = s[S_DISSIPATION].std_error();
                e.production = s[S_PRODUCTION].std_error();
                e.diffusion = s[S_DIFFUSION].std_error();
                e.residual = s[S_RESIDUAL].std_error();
                for i in 0..3 {
                    e.spin[i] = s[S_SPIN + i].std_error();
                }
                e.energy_flux_spin = s[S_FLUX_SPIN].std_error();
                e.spin_diffusion = s[S_SPIN_DIFFUSION].std_error();
                e.residual_closed = s[S_RESIDUAL_CLOSED].std_error();
                e.only_where_defined(b)
            })
            .collect()
    }
}

/// The delta-method errors of a bin's derived values (module
/// documentation): the gradient of each at the ensemble inputs, applied to
/// the blocked frame inputs (the caller blanks those of undefined values,
/// [`BinErrors::only_where_defined`]).
fn derived_errors(
    b: &BinProfile,
    all: &BlockCovariance<INPUTS>,
    local: &BlockCovariance<INPUTS>,
    d: f64,
) -> BinErrors {
    use Input::*;
    let mut e = BinErrors::default();
    let unit = |c: &BlockCovariance<INPUTS>, i: Input| {
        let mut g = [0.0; INPUTS];
        g[i as usize] = 1.0;
        c.std_error(&g)
    };
    // `se(k, powers)`: the delta-method error of the power product
    // `k Π x_i^{e_i}` of the inputs `x` blocked in the covariance (errors of
    // undefined values are blanked later: `BinErrors::only_where_defined`).
    if let Some(x) = inputs(b, true) {
        let se = |k, powers: &[(Input, f64)]| local.std_error(&power_gradient(&x, k, powers));
        e.grain_density = unit(local, Density);
        e.friction = se(1.0, &[(StressXy, 1.0), (Pressure, -1.0)]);
        e.scaled_temperature = se(1.0, &[(Density, 1.0), (Temperature, 1.0), (Pressure, -1.0)]);
        e.dissipation_scaled = se(
            d,
            &[(Dissipation, 1.0), (Pressure, -1.0), (Temperature, -0.5)],
        );
    }
    let Some(x) = inputs(b, false) else {
        return e;
    };
    let se = |k, powers: &[(Input, f64)]| all.std_error(&power_gradient(&x, k, powers));
    e.shear_rate = unit(all, ShearRate);
    e.temperature_derivative = unit(all, TemperatureDerivative);
    e.relative_diffusion = se(1.0, &[(Diffusion, 1.0), (Dissipation, -1.0)]);
    e.conductivity = se(-1.0, &[(Flux, 1.0), (TemperatureDerivative, -1.0)]);
    e.inertial_number = se(d, &[(ShearRate, 1.0), (Density, 0.5), (Pressure, -0.5)]);
    e.fluidity_scaled = se(
        d,
        &[
            (ShearRate, 1.0),
            (Pressure, 1.0),
            (StressXy, -1.0),
            (Temperature, -0.5),
        ],
    );
    e.conductivity_scaled = se(
        -1.0 / d,
        &[
            (Flux, 1.0),
            (TemperatureDerivative, -1.0),
            (Temperature, 0.5),
            (Pressure, -1.0),
        ],
    );
    let sign = x[TemperatureDerivative as usize].signum();
    e.temperature_gradient_ratio = se(
        d * sign,
        &[(TemperatureDerivative, 1.0), (Temperature, -1.0)],
    );
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cg::{derive_profile, Grid, Primary};

    /// An error for every value (a struct literal without `..`: a new field
    /// breaks this test until it is listed).
    fn all_errors() -> BinErrors {
        let e = Some(1.0);
        BinErrors {
            packing_fraction: e,
            velocity: [e; 3],
            granular_temperature: e,
            pressure: e,
            stress: [e; 9],
            contact_stress: [e; 9],
            kinetic_stress: [e; 9],
            energy_flux: e,
            energy_flux_contact: e,
            energy_flux_kinetic: e,
            spin: [e; 3],
            energy_flux_spin: e,
            grain_density: e,
            shear_rate: e,
            temperature_derivative: e,
            dissipation: e,
            friction: e,
            production: e,
            diffusion: e,
            residual: e,
            spin_diffusion: e,
            residual_closed: e,
            relative_diffusion: e,
            conductivity: e,
            inertial_number: e,
            scaled_temperature: e,
            fluidity_scaled: e,
            dissipation_scaled: e,
            conductivity_scaled: e,
            temperature_gradient_ratio: e,
        }
    }

    #[test]
    fn errors_are_kept_exactly_where_the_value_is_defined() {
        // Each BinErrors field against the BinProfile field of the same
        // name, through their JSON: null value (or component) ⇒ null error,
        // number ⇒ the error kept. Empty bins (every derived value
        // undefined) and filled bins of a sheared profile.
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 4.0, 1.0, true).unwrap();
        let n = grid.n_bins;
        let mut primary = vec![Primary::default(); n];
        for (b, p) in primary.iter_mut().enumerate().filter(|(b, _)| b % 4 != 0) {
            let y = grid.bin_centre(b);
            p.y = y;
            p.packing_fraction = 0.5;
            p.grain_density = Some(1.0);
            p.velocity = Some([0.1 * y, 0.0, 0.0]);
            p.granular_temperature = Some(1e-3 * (1.0 + y * y));
            p.contact_stress = [-1.0, 0.3, 0.0, 0.3, -1.0, 0.0, 0.0, 0.0, -1.0];
            p.dissipation = 1e-3;
            p.flux_contact = 1e-4 * y;
            p.spin = Some([0.0, 0.0, -0.05]);
            p.flux_spin = 1e-5 * y * y;
        }
        let (mut kept, mut blanked) = (0, 0);
        for b in derive_profile(&primary, &grid) {
            let v = serde_json::to_value(b).unwrap();
            let e = serde_json::to_value(all_errors().only_where_defined(&b)).unwrap();
            for (key, se) in e.as_object().unwrap() {
                let value = &v[key];
                assert!(
                    !value.is_null() || v.get(key).is_some(),
                    "{key}: no such value"
                );
                let pairs: Vec<(&serde_json::Value, &serde_json::Value)> = match (value, se) {
                    (serde_json::Value::Array(a), serde_json::Value::Array(s)) => {
                        a.iter().zip(s).collect()
                    }
                    _ => vec![(value, se)],
                };
                for (x, s) in pairs {
                    if x.is_null() {
                        assert!(s.is_null(), "{key} undefined at y = {} has se {s}", b.y);
                        blanked += 1;
                    } else {
                        assert_eq!(s.as_f64(), Some(1.0), "{key} defined at y = {}", b.y);
                        kept += 1;
                    }
                }
            }
        }
        assert!(kept > 0 && blanked > 0, "kept {kept}, blanked {blanked}");
    }
}
