//! The moment layout of one (bin, interval) row of the coarse-graining
//! (analyzer/README.md, Coarse-graining and Ensemble averages): which weighted sum each column holds, and one grain's
//! unit moments (its row before the bin weights).
//!
//! A grain `g` of interval `j` (bin centres `y_j ≤ y_g < y_{j+1}`, interval
//! fraction `t`), with velocity `v` shifted by the reference profile and
//! `ρ = m_g/V_g`, adds to the row of bin `B` its unit moments times its bin
//! weights: the per-mass weight `W̃ = W̃_gB` for the first
//! [`MASS_MOMENTS`] columns, the per-volume weight `W = W_gB` for the
//! others. Runs of columns hold a vector or a power series: `MASS_T + k`
//! is `ΣW̃ t^k`, `RHO_VV + 3i + j` is `ΣρW v_i v_j`, and so on.

/// `ΣW̃ t^k`, `k = 0, 1, 2` (three columns; `k = 0` is the bin's mass weight).
pub(crate) const MASS_T: usize = 0;
/// `ΣW̃ v_i` (three columns).
pub(crate) const MASS_V: usize = 3;
/// `ΣW̃ t v_i` (three columns).
pub(crate) const MASS_TV: usize = 6;
/// `ΣW̃ |v|²`.
pub(crate) const MASS_E: usize = 9;
/// `ΣW̃ ρ` (the per-mass grain density).
pub(crate) const MASS_RHO: usize = 10;
/// `ΣW̃ ω_k` (three columns: the mean spin `{ω}`).
pub(crate) const MASS_W: usize = 11;
/// Moments weighted by `W̃` (the columns before this one).
pub(crate) const MASS_MOMENTS: usize = 14;
/// `ΣW` (the packing fraction).
pub(crate) const VOLUME: usize = 14;
/// `ΣρW t^k`, `k = 0 ..= 3` (four columns).
pub(crate) const RHO_T: usize = 15;
/// `ΣρW v_i` (three columns).
pub(crate) const RHO_V: usize = 19;
/// `ΣρW t v_i` (three columns).
pub(crate) const RHO_TV: usize = 22;
/// `ΣρW t² v_i` (three columns).
pub(crate) const RHO_TTV: usize = 25;
/// `ΣρW v_i v_j`, row-major (nine columns).
pub(crate) const RHO_VV: usize = 28;
/// `ΣρW t v_i v_y` (three columns).
pub(crate) const RHO_TVVY: usize = 37;
/// `ΣρW |v|²`.
pub(crate) const RHO_E: usize = 40;
/// `ΣρW t |v|²`.
pub(crate) const RHO_TE: usize = 41;
/// `ΣρW |v|² v_y`.
pub(crate) const RHO_EVY: usize = 42;
/// `ΣW σ_iy v_i`.
pub(crate) const SIGMA_V: usize = 43;
/// `ΣW σ_iy` (three columns).
pub(crate) const SIGMA_Y: usize = 44;
/// `ΣW t σ_iy` (three columns).
pub(crate) const SIGMA_TY: usize = 47;
/// `ΣW τ_ky ω_k`, with `τ_ky = (1/V_g) Σ_c (ℓ_c × F_c)_k ℓ_c,y` the
/// grain's spin moment ([`crate::cg::GrainTerms::spin_moment`]).
pub(crate) const SPIN_V: usize = 50;
/// `ΣW τ_ky` (three columns).
pub(crate) const SPIN_Y: usize = 51;
/// `ΣW t τ_ky` (three columns).
pub(crate) const SPIN_TY: usize = 54;
/// `ΣW σ_ij` for the six components that are not `σ_iy`, in the order of
/// [`SIGMA_OTHER`], then `ΣW χ_g/V_g` ([`CHI`]): the plain per-bin sums,
/// kept in the same rows so one accumulation serves both.
pub(crate) const SIGMA_REST: usize = 57;
/// `ΣW χ_g/V_g`.
pub(crate) const CHI: usize = 63;
/// The row-major `σ` indices of `SIGMA_REST..SIGMA_REST + 6`.
pub(crate) const SIGMA_OTHER: [usize; 6] = [0, 2, 3, 5, 6, 8];
/// Moments per (bin, interval).
pub const MOMENTS: usize = 64;

/// Row stride of the moment arrays (the 64 moments: rows are whole vector
/// registers, eight of AVX-512, sixteen of AVX2).
pub(crate) const STRIDE: usize = 64;

/// Per-bin sums of a frame, from its moment rows: `ΣW`, `ΣW̃ρ`, `ΣW σ` (9),
/// `ΣW χ/V`, `ΣW̃`.
pub(crate) const BIN_SUMS: usize = 13;
pub(crate) const B_W: usize = 0;
pub(crate) const B_RHO: usize = 1;
pub(crate) const B_SIGMA: usize = 2;
pub(crate) const B_CHI: usize = 11;
pub(crate) const B_MASS: usize = 12;

/// The moments of one grain with unit bin weights (`v`: its shifted
/// velocity; `w`: its spin `ω`; `tau`: its spin moment `τ_ky`, `k = x, y, z`;
/// `chi`: `χ_g/V_g`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn unit_moments(
    u: &mut [f64; STRIDE],
    v: [f64; 3],
    w: [f64; 3],
    t: f64,
    rho: f64,
    sigma: &[f64; 9],
    tau: [f64; 3],
    chi: f64,
) {
    const { assert!(MASS_MOMENTS == VOLUME && MASS_RHO < MASS_MOMENTS) };
    const { assert!(MOMENTS == STRIDE && CHI == MOMENTS - 1) };
    let t2 = t * t;
    let vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    u[MASS_T] = 1.0;
    u[MASS_T + 1] = t;
    u[MASS_T + 2] = t2;
    u[MASS_E] = vv;
    u[MASS_RHO] = rho;
    u[VOLUME] = 1.0;
    u[RHO_T] = rho;
    u[RHO_T + 1] = rho * t;
    u[RHO_T + 2] = rho * t2;
    u[RHO_T + 3] = rho * t2 * t;
    u[RHO_E] = rho * vv;
    u[RHO_TE] = rho * t * vv;
    u[RHO_EVY] = rho * vv * v[1];
    let (mut sv, mut tw) = (0.0, 0.0);
    for i in 0..3 {
        u[MASS_W + i] = w[i];
        tw += tau[i] * w[i];
        u[SPIN_Y + i] = tau[i];
        u[SPIN_TY + i] = t * tau[i];
        u[MASS_V + i] = v[i];
        u[MASS_TV + i] = t * v[i];
        u[RHO_V + i] = rho * v[i];
        u[RHO_TV + i] = rho * t * v[i];
        u[RHO_TTV + i] = rho * t2 * v[i];
        for j in 0..3 {
            u[RHO_VV + 3 * i + j] = rho * v[i] * v[j];
        }
        u[RHO_TVVY + i] = rho * t * v[i] * v[1];
        let siy = sigma[3 * i + 1];
        sv += siy * v[i];
        u[SIGMA_Y + i] = siy;
        u[SIGMA_TY + i] = t * siy;
    }
    u[SIGMA_V] = sv;
    u[SPIN_V] = tw;
    for (k, &c) in SIGMA_OTHER.iter().enumerate() {
        u[SIGMA_REST + k] = sigma[c];
    }
    u[CHI] = chi;
}
