//! `d/dy` on the uniform bin grid (spacing `s`).
//!
//! Scheme (second order everywhere on a full grid):
//! * inside: central difference `f'_b = (f_{b+1} − f_{b−1}) / 2s`;
//! * at an end, or next to an undefined value: the one-sided second-order
//!   formula towards the defined side, `f'_b = ∓(3f_b − 4f_{b±1} + f_{b±2}) / 2s`
//!   (upper sign: forward);
//! * when only one neighbour is defined on either side: the first-order
//!   difference with it; otherwise undefined.

/// Derivative of `f` (undefined entries `None`) on a grid of spacing `s`.
pub fn derivative(f: &[Option<f64>], s: f64) -> Vec<Option<f64>> {
    let n = f.len();
    let at = |i: isize| -> Option<f64> {
        if i < 0 || i as usize >= n {
            None
        } else {
            f[i as usize]
        }
    };
    (0..n as isize)
        .map(|b| {
            let c = at(b)?;
            match (at(b - 1), at(b + 1)) {
                (Some(m), Some(p)) => Some((p - m) / (2.0 * s)),
                (m, p) => {
                    if let (Some(p1), Some(p2)) = (p, at(b + 2)) {
                        Some((-3.0 * c + 4.0 * p1 - p2) / (2.0 * s))
                    } else if let (Some(m1), Some(m2)) = (m, at(b - 2)) {
                        Some((3.0 * c - 4.0 * m1 + m2) / (2.0 * s))
                    } else if let Some(p1) = p {
                        Some((p1 - c) / s)
                    } else {
                        m.map(|m1| (c - m1) / s)
                    }
                }
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_for_quadratics_on_a_full_grid() {
        let s = 0.5;
        let f: Vec<Option<f64>> = (0..7)
            .map(|b| {
                let y = b as f64 * s;
                Some(1.0 + 2.0 * y - 3.0 * y * y)
            })
            .collect();
        let d = derivative(&f, s);
        for (b, v) in d.iter().enumerate() {
            let y = b as f64 * s;
            assert!((v.unwrap() - (2.0 - 6.0 * y)).abs() < 1e-12, "{b}: {v:?}");
        }
    }

    #[test]
    fn holes_use_one_sided_formulas_or_give_none() {
        let f = [Some(0.0), Some(1.0), None, Some(3.0), Some(4.0), Some(5.0)];
        let d = derivative(&f, 1.0);
        assert_eq!(d[2], None);
        assert_eq!(d[1], Some(1.0)); // first order backward
        assert_eq!(d[3], Some(1.0)); // second order forward
        assert_eq!(derivative(&[Some(1.0)], 1.0), vec![None]);
    }
}
