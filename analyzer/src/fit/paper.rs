//! The paper's Table of linear fits (SI, "Linear fits", `φ ≥ φ₀`), the row
//! table.md prints beside ours: embedded from `paper-table.toml`, a copy of
//! the fit-table part of the SI transcription (`si-tables.toml`).

use serde::Deserialize;

/// The embedded TOML.
const PAPER_TABLE: &str = include_str!("paper-table.toml");

/// One row of the paper's Table (3D or 2D).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperFit {
    /// 2 or 3.
    pub dim: u32,
    /// `μ₀` (printed without an error).
    pub mu0: f64,
    /// `φ₀`.
    pub phi0: f64,
    /// Its error.
    pub phi0_error: f64,
    /// `m_X`.
    #[serde(rename = "m_X")]
    pub m_x: f64,
    /// Its error.
    #[serde(rename = "m_X_error")]
    pub m_x_error: f64,
    /// `m_K`.
    #[serde(rename = "m_K")]
    pub m_k: f64,
    /// Its error.
    #[serde(rename = "m_K_error")]
    pub m_k_error: f64,
    /// `m_g`.
    pub m_g: f64,
    /// Its error.
    pub m_g_error: f64,
    /// `m_μ`.
    pub m_mu: f64,
    /// Its error.
    pub m_mu_error: f64,
    /// r.
    pub r: f64,
    /// Its error.
    pub r_error: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PaperTable {
    #[allow(dead_code)]
    version: u32,
    fit: Vec<PaperFit>,
}

/// The paper's rows, 3D first.
pub fn paper_fits() -> Vec<PaperFit> {
    // The embedded file is parsed by the unit test below: it cannot fail
    // at run time unless the test fails.
    toml::from_str::<PaperTable>(PAPER_TABLE)
        .map(|t| t.fit)
        .unwrap_or_default()
}

/// The paper's row for dimension `dim`.
pub fn paper_fit(dim: u32) -> Option<PaperFit> {
    paper_fits().into_iter().find(|f| f.dim == dim)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::exponent::exponent_r;

    #[test]
    fn the_embedded_table_has_the_values_of_issue_22() {
        toml::from_str::<PaperTable>(PAPER_TABLE).expect("paper-table.toml parses");
        // Issue 22's table: 3D 0.32 | 0.611 ± 0.002 | 37.6 ± 15.7 |
        // 39.4 ± 15.8 | 33.4 ± 11.3 | 12.3 ± 1.5 | 0.157 ± 0.12; 2D 0.23 |
        // 0.825 ± 0.001 | 101.5 ± 38.5 | 701 ± 2113 | 94.3 ± 26.1 |
        // 27.6 ± 0.4 | 0.174 ± 0.170.
        let t3 = paper_fit(3).unwrap();
        let expect3 = [
            0.32, 0.611, 0.002, 37.6, 15.7, 39.4, 15.8, 33.4, 11.3, 12.3, 1.5, 0.157, 0.12,
        ];
        let t2 = paper_fit(2).unwrap();
        let expect2 = [
            0.23, 0.825, 0.001, 101.5, 38.5, 701.0, 2113.0, 94.3, 26.1, 27.6, 0.4, 0.174, 0.170,
        ];
        for (t, e) in [(t3, expect3), (t2, expect2)] {
            let got = [
                t.mu0,
                t.phi0,
                t.phi0_error,
                t.m_x,
                t.m_x_error,
                t.m_k,
                t.m_k_error,
                t.m_g,
                t.m_g_error,
                t.m_mu,
                t.m_mu_error,
                t.r,
                t.r_error,
            ];
            for (g, e) in got.iter().zip(e) {
                // 2113.4 is printed 2113 in the issue: to 0.5 of the last digit.
                assert!((g - e).abs() <= 0.5, "{g} vs {e}");
                if e < 1000.0 {
                    assert!((g - e).abs() < 1e-12, "{g} vs {e}");
                }
            }
            // The paper's r follows from its slopes (analyzer/README.md).
            let r = exponent_r(t.m_x, t.m_k, t.m_mu).unwrap();
            assert!((r - t.r).abs() < 5e-4, "{r} vs {}", t.r);
        }
        assert_eq!(paper_fits().len(), 2);
    }
}
