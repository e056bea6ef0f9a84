//! The contraction of the moment rows with a mean profile: the fluctuation
//! sums of a bin (`T`, the kinetic stress, the parts of the flux `q_y`)
//! from the raw moments, the mean-minus-reference offsets `δ` of the
//! bin centres (see [`super`]) and the mean spin `⟨ω⟩` of the bin centres.

use super::sub;
use crate::cg::band::Band;
use crate::cg::moments::*;

/// Fluctuation sums of one bin after contraction (before normalisation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contracted {
    /// `ΣW ½|u'|²`.
    pub temperature: f64,
    /// `ΣρW u'_i u'_j`.
    pub kinetic: [f64; 9],
    /// `ΣρW ½|u'|² u'_y`.
    pub flux_kinetic: f64,
    /// `−ΣW σ_iy u'_i`.
    pub flux_contact: f64,
    /// `−ΣW τ_ky ω'_k`.
    pub flux_spin: f64,
}

/// Contracts the moments `m` of one (bin, interval) entry with the interval's
/// mean-minus-reference `a + t b` and mean spin `wa + t wb`, adding to `out`.
pub fn contract(
    m: &[f64],
    a: [f64; 3],
    b: [f64; 3],
    wa: [f64; 3],
    wb: [f64; 3],
    out: &mut Contracted,
) {
    let dot = |x: [f64; 3], y: [f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
    let (aa, ab, bb) = (dot(a, a), dot(a, b), dot(b, b));
    let mut t = m[MASS_E] + aa * m[MASS_T] + 2.0 * ab * m[MASS_T + 1] + bb * m[MASS_T + 2];
    for i in 0..3 {
        t -= 2.0 * (a[i] * m[MASS_V + i] + b[i] * m[MASS_TV + i]);
    }
    out.temperature += 0.5 * t;
    for i in 0..3 {
        for j in 0..3 {
            out.kinetic[3 * i + j] += m[RHO_VV + 3 * i + j]
                - a[j] * m[RHO_V + i]
                - b[j] * m[RHO_TV + i]
                - a[i] * m[RHO_V + j]
                - b[i] * m[RHO_TV + j]
                + a[i] * a[j] * m[RHO_T]
                + (a[i] * b[j] + b[i] * a[j]) * m[RHO_T + 1]
                + b[i] * b[j] * m[RHO_T + 2];
        }
    }
    // ½ Σ ρW |v − c|² (v_y − c_y), c = a + t b.
    let (ay, by) = (a[1], b[1]);
    let t1 = m[RHO_EVY];
    let t2 = ay * m[RHO_E] + by * m[RHO_TE];
    let mut t3 = 0.0;
    let mut t4 = 0.0;
    for i in 0..3 {
        t3 += a[i] * m[RHO_VV + 3 * i + 1] + b[i] * m[RHO_TVVY + i];
        t4 += a[i] * ay * m[RHO_V + i]
            + (a[i] * by + b[i] * ay) * m[RHO_TV + i]
            + b[i] * by * m[RHO_TTV + i];
    }
    let t5 = aa * m[RHO_V + 1] + 2.0 * ab * m[RHO_TV + 1] + bb * m[RHO_TTV + 1];
    let t6 = aa * ay * m[RHO_T]
        + (aa * by + 2.0 * ab * ay) * m[RHO_T + 1]
        + (2.0 * ab * by + bb * ay) * m[RHO_T + 2]
        + bb * by * m[RHO_T + 3];
    out.flux_kinetic += 0.5 * (t1 - t2 - 2.0 * t3 + 2.0 * t4 + t5 - t6);
    let mut c = m[SIGMA_V];
    for i in 0..3 {
        c -= a[i] * m[SIGMA_Y + i] + b[i] * m[SIGMA_TY + i];
    }
    out.flux_contact -= c;
    let mut c = m[SPIN_V];
    for k in 0..3 {
        c -= wa[k] * m[SPIN_Y + k] + wb[k] * m[SPIN_TY + k];
    }
    out.flux_spin -= c;
}

/// Contracts all intervals of bin `b` with the node offsets `delta(j)` and
/// the node spins `spin[j]`.
pub(crate) fn contract_bin(
    moments: &[f64],
    b: usize,
    band: Band,
    n: usize,
    delta: impl Fn(usize) -> [f64; 3],
    spin: &[[f64; 3]],
    out: &mut Contracted,
) {
    for (j, row) in band.bin_rows(b, n) {
        let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
        if m[MASS_T] == 0.0 {
            continue;
        }
        let a = delta(j);
        let bb = sub(delta(j + 1), a);
        contract(m, a, bb, spin[j], sub(spin[j + 1], spin[j]), out);
    }
}
