//! Bin fields: the primary averages and the derived quantities (analyzer/README.md, Coarse-graining).
//!
//! Primary fields of a bin (per-volume `[·]`, per-mass `{·}`, see
//! [`super::streamlines`]): packing fraction `φ = [1]`, mean velocity
//! `⟨u⟩ = {u}`, granular temperature `T = {½|u'|²}`, contact stress
//! `[σ_g^con]`, kinetic stress `[−ρ u'⊗u']`, the two parts of the
//! fluctuating-energy flux `q_y = [−σ^con_{g,iy} u'_{g,i}] + [½ρ|u'|² u'_y]`,
//! dissipation `χ = [χ_g/V_g]`, the mean grain density `{ρ_g}` used as
//! `ρ` in `I` and `Θ`; and, beyond the paper's budget, the mean spin
//! `⟨ω⟩ = {ω}` and the spin part of the contact energy flux
//! `q^spin_y = [−τ_{g,ky} ω'_{g,k}]` ([`super::grains`]).
//!
//! Derived ([`derive_profile`]), with `d/dy` from [`super::derivatives`]:
//! `σ = σ^con + σ^kin`, pressure `p = −tr σ/dim`, shear rate
//! `γ̇ = d⟨u_x⟩/dy`, production `P = σ_iy d⟨u_i⟩/dy`, diffusion
//! `D = −dq_y/dy`, residual `R = P + D − χ`, relative diffusion `α = D/χ`,
//! spin diffusion `D^spin = −dq^spin_y/dy` and the closed residual
//! `R + D^spin`,
//! conductivity `κ = −q_y/(dT/dy)`, friction `μ = |σ_xy|/p`, inertial
//! number `I = |γ̇| d̄ √(ρ/p)`, `Θ = ρT/p`, fluidity `g = |γ̇|/μ` scaled
//! `g d̄/√T`,
//! `𝒳 = χ d̄/(p√T)`, `𝒦 = κ√T/(p d̄)`, and `|dT/dy| d̄/T` (analyzer/README.md, Fits and the exponent r κ
//! filter). A quantity that cannot be formed is a [`Value::Undefined`] with
//! the reason, never NaN.

use super::derivatives::derivative;
use super::streamlines::Grid;

/// A value, or why it is undefined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// A finite number.
    Defined(f64),
    /// Undefined, with the reason.
    Undefined(&'static str),
}

impl Value {
    /// The number, if defined.
    pub fn get(self) -> Option<f64> {
        match self {
            Value::Defined(x) => Some(x),
            Value::Undefined(_) => None,
        }
    }
    /// The reason, if undefined.
    pub fn reason(self) -> Option<&'static str> {
        match self {
            Value::Defined(_) => None,
            Value::Undefined(r) => Some(r),
        }
    }
    /// `Defined(x)` when `x` is finite, else `Undefined(reason)`.
    pub fn finite(x: f64, reason: &'static str) -> Self {
        if x.is_finite() {
            Value::Defined(x)
        } else {
            Value::Undefined(reason)
        }
    }
    /// From an option.
    pub fn from_option(x: Option<f64>, reason: &'static str) -> Self {
        match x {
            Some(x) => Value::finite(x, reason),
            None => Value::Undefined(reason),
        }
    }
    /// Combines two values; the first undefined reason wins.
    fn and(self, other: Value) -> Result<(f64, f64), Value> {
        match (self, other) {
            (Value::Defined(a), Value::Defined(b)) => Ok((a, b)),
            (Value::Undefined(r), _) | (_, Value::Undefined(r)) => Err(Value::Undefined(r)),
        }
    }
}

impl serde::Serialize for Value {
    /// A defined value as a number, an undefined one as `null`.
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Value::Defined(x) => s.serialize_f64(*x),
            Value::Undefined(_) => s.serialize_none(),
        }
    }
}

/// Primary (averaged) fields of one bin.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Primary {
    /// Bin centre.
    pub y: f64,
    /// `φ = [1]`.
    pub packing_fraction: f64,
    /// `{ρ_g}`, `None` in an empty bin.
    pub grain_density: Option<f64>,
    /// `⟨u⟩ = {u}`, `None` in an empty bin.
    pub velocity: Option<[f64; 3]>,
    /// `T = {½|u'|²}`, `None` in an empty bin.
    pub granular_temperature: Option<f64>,
    /// `[σ_g^con]`, row-major.
    pub contact_stress: [f64; 9],
    /// `[−ρ u'⊗u']`, row-major.
    pub kinetic_stress: [f64; 9],
    /// `[−σ^con_{g,iy} u'_{g,i}]`.
    pub flux_contact: f64,
    /// `[½ ρ |u'|² u'_y]`.
    pub flux_kinetic: f64,
    /// `⟨ω⟩ = {ω}`, `None` in an empty bin.
    pub spin: Option<[f64; 3]>,
    /// `[−τ_{g,ky} ω'_{g,k}]`, the spin part of the contact energy flux.
    pub flux_spin: f64,
    /// `χ = [χ_g/V_g]`.
    pub dissipation: f64,
}

/// All fields of one bin (serialised with undefined values as `null`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BinProfile {
    /// Bin centre `y_b`.
    pub y: f64,
    /// Whether the centre lies between the plates' inner faces.
    pub inside_gap: bool,
    /// Whether the bin is in the bulk (middle half of the gap).
    pub bulk: bool,
    /// `φ`.
    pub packing_fraction: f64,
    /// `{ρ_g}`.
    pub grain_density: Value,
    /// `⟨u⟩`.
    pub velocity: [Value; 3],
    /// `T`.
    pub granular_temperature: Value,
    /// `σ^con`.
    pub contact_stress: [f64; 9],
    /// `σ^kin`.
    pub kinetic_stress: [f64; 9],
    /// `σ = σ^con + σ^kin`.
    pub stress: [f64; 9],
    /// `p = −tr σ / dim`.
    pub pressure: f64,
    /// `q_y` (both parts).
    pub energy_flux: f64,
    /// Contact part of `q_y`.
    pub energy_flux_contact: f64,
    /// Kinetic part of `q_y`.
    pub energy_flux_kinetic: f64,
    /// Mean spin `⟨ω⟩`.
    pub spin: [Value; 3],
    /// The spin part of the contact energy flux, `q^spin_y = [−τ_ky ω'_k]`
    /// (not in `q_y`: the paper's budget leaves it out).
    pub energy_flux_spin: f64,
    /// `χ`.
    pub dissipation: f64,
    /// `γ̇ = d⟨u_x⟩/dy`.
    pub shear_rate: Value,
    /// `dT/dy`.
    pub temperature_derivative: Value,
    /// `P = σ_iy d⟨u_i⟩/dy`.
    pub production: Value,
    /// `D = −dq_y/dy`.
    pub diffusion: Value,
    /// `R = P + D − χ`.
    pub residual: Value,
    /// `α = D/χ`.
    pub relative_diffusion: Value,
    /// `D^spin = −dq^spin_y/dy`.
    pub spin_diffusion: Value,
    /// `R + D^spin`: the residual of the budget of translational and spin
    /// fluctuation energy.
    pub residual_closed: Value,
    /// `κ = −q_y/(dT/dy)`.
    pub conductivity: Value,
    /// `μ = |σ_xy|/p` (analyzer/README.md, Coarse-graining writes `σ_xy/p` for its flows, where
    /// `σ_xy > 0`; a magnitude where `u_x` has a maximum, as in a chute).
    pub friction: Value,
    /// `I = |γ̇| d̄ √(ρ/p)`.
    pub inertial_number: Value,
    /// `Θ = ρT/p`.
    pub scaled_temperature: Value,
    /// `g d̄/√T` with `g = |γ̇|/μ`.
    pub fluidity_scaled: Value,
    /// `𝒳 = χ d̄/(p√T)`.
    pub dissipation_scaled: Value,
    /// `𝒦 = κ√T/(p d̄)`.
    pub conductivity_scaled: Value,
    /// `|dT/dy| d̄/T`.
    pub temperature_gradient_ratio: Value,
}

const EMPTY: &str = "empty bin";
const NO_DERIVATIVE: &str = "derivative undefined (empty neighbours)";
const NO_PRESSURE: &str = "p <= 0";
const NO_DISSIPATION: &str = "chi = 0";
const NO_GRADIENT: &str = "dT/dy = 0";
const NO_TEMPERATURE: &str = "T = 0";
const NO_FRICTION: &str = "mu = 0";

/// Derives every field of every bin from the primary fields.
pub fn derive_profile(primary: &[Primary], grid: &Grid) -> Vec<BinProfile> {
    let s = grid.bin_spacing;
    let d = grid.mean_diameter;
    let dim = grid.dim as f64;
    let comp = |i: usize| -> Vec<Option<f64>> {
        primary.iter().map(|p| p.velocity.map(|u| u[i])).collect()
    };
    let du: [Vec<Option<f64>>; 3] = [
        derivative(&comp(0), s),
        derivative(&comp(1), s),
        derivative(&comp(2), s),
    ];
    let t: Vec<Option<f64>> = primary.iter().map(|p| p.granular_temperature).collect();
    let dt = derivative(&t, s);
    let q: Vec<Option<f64>> = primary
        .iter()
        .map(|p| Some(p.flux_contact + p.flux_kinetic))
        .collect();
    let dq = derivative(&q, s);
    let q_spin: Vec<Option<f64>> = primary.iter().map(|p| Some(p.flux_spin)).collect();
    let dq_spin = derivative(&q_spin, s);
    primary
        .iter()
        .enumerate()
        .map(|(b, p)| {
            let mut stress = [0.0; 9];
            for k in 0..9 {
                stress[k] = p.contact_stress[k] + p.kinetic_stress[k];
            }
            let pressure = -(stress[0] + stress[4] + stress[8]) / dim;
            let q_y = p.flux_contact + p.flux_kinetic;
            let chi = p.dissipation;
            let velocity = match p.velocity {
                Some(u) => u.map(|x| Value::finite(x, EMPTY)),
                None => [Value::Undefined(EMPTY); 3],
            };
            let rho = Value::from_option(p.grain_density, EMPTY);
            let temp = Value::from_option(p.granular_temperature, EMPTY);
            let shear_rate = Value::from_option(du[0][b], NO_DERIVATIVE);
            let temperature_derivative = Value::from_option(dt[b], NO_DERIVATIVE);
            let production = match (du[0][b], du[1][b], du[2][b]) {
                (Some(a), Some(c), Some(e)) => {
                    Value::finite(stress[1] * a + stress[4] * c + stress[7] * e, NO_DERIVATIVE)
                }
                _ => Value::Undefined(NO_DERIVATIVE),
            };
            let diffusion = Value::from_option(dq[b].map(|x| -x), NO_DERIVATIVE);
            let residual = match production.and(diffusion) {
                Ok((pp, dd)) => Value::finite(pp + dd - chi, NO_DERIVATIVE),
                Err(v) => v,
            };
            let spin_diffusion = Value::from_option(dq_spin[b].map(|x| -x), NO_DERIVATIVE);
            let residual_closed = match residual.and(spin_diffusion) {
                Ok((rr, dd)) => Value::finite(rr + dd, NO_DERIVATIVE),
                Err(v) => v,
            };
            let spin = match p.spin {
                Some(w) => w.map(|x| Value::finite(x, EMPTY)),
                None => [Value::Undefined(EMPTY); 3],
            };
            let relative_diffusion = match diffusion {
                Value::Defined(dd) if chi > 0.0 => Value::finite(dd / chi, NO_DISSIPATION),
                Value::Defined(_) => Value::Undefined(NO_DISSIPATION),
                u => u,
            };
            let gradient = match temp.and(temperature_derivative) {
                Ok((tt, g)) if tt > 0.0 => Value::finite(g.abs() * d / tt, NO_TEMPERATURE),
                Ok(_) => Value::Undefined(NO_TEMPERATURE),
                Err(v) => v,
            };
            let conductivity = match temp.and(temperature_derivative) {
                Ok((tt, g)) if g != 0.0 && g.abs() * d > 1e-12 * tt.abs() => {
                    Value::finite(-q_y / g, NO_GRADIENT)
                }
                Ok(_) => Value::Undefined(NO_GRADIENT),
                Err(v) => v,
            };
            // `μ`, `I` and `g` are magnitudes (the μ(I) rheology's
            // `|τ|/p`, `|γ̇| d̄ √(ρ/p)`): where `u_x` has a maximum, as in a
            // chute between plates at rest, `γ̇` and `σ_xy` change sign
            // together above it, and those bins are as sheared as the
            // ones below (`P = σ_xy γ̇ > 0` on both sides).
            let friction = if pressure > 0.0 {
                Value::finite(stress[1].abs() / pressure, NO_PRESSURE)
            } else {
                Value::Undefined(NO_PRESSURE)
            };
            let with_p = |f: &dyn Fn(f64) -> f64| -> Value {
                if pressure > 0.0 {
                    Value::finite(f(pressure), NO_PRESSURE)
                } else {
                    Value::Undefined(NO_PRESSURE)
                }
            };
            let inertial_number = match shear_rate.and(rho) {
                Ok((g, r)) => with_p(&|pp| g.abs() * d * (r / pp).sqrt()),
                Err(v) => v,
            };
            let scaled_temperature = match temp.and(rho) {
                Ok((tt, r)) => with_p(&|pp| r * tt / pp),
                Err(v) => v,
            };
            let sqrt_t = match temp {
                Value::Defined(tt) if tt > 0.0 => Value::Defined(tt.sqrt()),
                Value::Defined(_) => Value::Undefined(NO_TEMPERATURE),
                u => u,
            };
            let fluidity_scaled = match (shear_rate.and(friction), sqrt_t) {
                (Ok((_, 0.0)), _) => Value::Undefined(NO_FRICTION),
                (Ok((g, m)), Value::Defined(st)) => {
                    Value::finite(g.abs() / m * d / st, NO_FRICTION)
                }
                (Err(v), _) | (_, v) => v,
            };
            let dissipation_scaled = match sqrt_t {
                Value::Defined(st) => with_p(&|pp| chi * d / (pp * st)),
                u => u,
            };
            let conductivity_scaled = match conductivity.and(sqrt_t) {
                Ok((k, st)) => with_p(&|pp| k * st / (pp * d)),
                Err(v) => v,
            };
            BinProfile {
                y: p.y,
                inside_gap: grid.inside_gap(b),
                bulk: grid.is_bulk(b),
                packing_fraction: p.packing_fraction,
                grain_density: rho,
                velocity,
                granular_temperature: temp,
                contact_stress: p.contact_stress,
                kinetic_stress: p.kinetic_stress,
                stress,
                pressure,
                energy_flux: q_y,
                energy_flux_contact: p.flux_contact,
                energy_flux_kinetic: p.flux_kinetic,
                spin,
                energy_flux_spin: p.flux_spin,
                dissipation: chi,
                shear_rate,
                temperature_derivative,
                production,
                diffusion,
                residual,
                relative_diffusion,
                spin_diffusion,
                residual_closed,
                conductivity,
                friction,
                inertial_number,
                scaled_temperature,
                fluidity_scaled,
                dissipation_scaled,
                conductivity_scaled,
                temperature_gradient_ratio: gradient,
            }
        })
        .collect()
}
