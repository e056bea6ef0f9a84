//! The band of a moment array: which slots of the interval-major rows
//! (`2h + 1` slots per interval, slot `q` of interval `j` being bin
//! `j + q − h`) the last pass may have written, so that clearing the rows,
//! adding them to the run totals and reading a bin's rows skip the rest.

use crate::cg::moments::STRIDE;

/// The slots `lo..hi` of the interval-major rows (half band `h`, `2h + 1`
/// slots per interval) that may be non-zero: every row of another slot is
/// zero, so the passes over the rows skip them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Band {
    /// Half band: `2h + 1` slots per interval.
    pub(crate) h: usize,
    /// First slot that may be non-zero.
    pub(crate) lo: usize,
    /// One past the last.
    pub(crate) hi: usize,
}

impl Band {
    /// Every slot.
    pub(crate) fn full(h: usize) -> Self {
        Self {
            h,
            lo: 0,
            hi: 2 * h + 1,
        }
    }

    /// No slot.
    pub(crate) fn empty(h: usize) -> Self {
        Self { h, lo: 0, hi: 0 }
    }

    /// Slots per interval.
    pub(crate) fn slots(self) -> usize {
        2 * self.h + 1
    }

    /// Grows the band to the smallest one holding itself and the slots `q`.
    pub(crate) fn include(&mut self, q: std::ops::Range<usize>) {
        if self.lo >= self.hi {
            (self.lo, self.hi) = (q.start, q.end);
        } else {
            self.lo = self.lo.min(q.start);
            self.hi = self.hi.max(q.end);
        }
    }

    /// Zeroes the band's rows of `moments` (`intervals` intervals), so that
    /// every row is zero, and empties the band.
    pub(crate) fn clear(&mut self, moments: &mut [f64], intervals: usize) {
        for range in self.row_ranges(intervals) {
            moments[range].iter_mut().for_each(|x| *x = 0.0);
        }
        *self = Band::empty(self.h);
    }

    /// The element ranges of the band's rows in a moment array of
    /// `intervals` intervals (one range per interval; none when empty).
    pub(crate) fn row_ranges(
        self,
        intervals: usize,
    ) -> impl Iterator<Item = std::ops::Range<usize>> {
        let slots = self.slots();
        let (lo, hi) = (self.lo, self.hi);
        (0..intervals)
            .filter(move |_| lo < hi)
            .map(move |j| (j * slots + lo) * STRIDE..(j * slots + hi) * STRIDE)
    }

    /// The rows of bin `b` in the band: `(j, j·slots + q)` for the
    /// intervals `j ∈ [0, n − 2]` with `q = b − j + h ∈ lo..hi` (which
    /// implies `j ∈ [b − h, b + h]`).
    pub(crate) fn bin_rows(self, b: usize, n: usize) -> impl Iterator<Item = (usize, usize)> {
        let slots = self.slots();
        let top = b + self.h;
        // q < hi ⇔ j > top − hi; q ≥ lo ⇔ j ≤ top − lo.
        let j_lo = (top + 1).saturating_sub(self.hi);
        let j_hi = if self.lo > top {
            None
        } else {
            Some((top - self.lo).min(n - 2))
        };
        j_hi.into_iter()
            .flat_map(move |j_hi| j_lo..=j_hi)
            .map(move |j| (j, j * slots + (top - j)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_rows_are_the_rows_of_the_bin_in_the_band_slots() {
        // Against the definition, by enumeration: row (j, q) belongs to bin
        // b = j + q − h, for every interval j ∈ [0, n − 2] and slot q of
        // the band; every half band, band and bin of small grids.
        for h in 1..6 {
            let slots = 2 * h + 1;
            for n in 2..12 {
                for lo in 0..=slots {
                    for hi in lo..=slots {
                        let band = Band { h, lo, hi };
                        for b in 0..n {
                            let got: Vec<_> = band.bin_rows(b, n).collect();
                            let want: Vec<_> = (0..n - 1)
                                .flat_map(|j| (lo..hi).map(move |q| (j, q)))
                                .filter(|&(j, q)| j + q == b + h)
                                .map(|(j, q)| (j, j * slots + q))
                                .collect();
                            assert_eq!(got, want, "h {h} n {n} band {lo}..{hi} bin {b}");
                        }
                    }
                }
            }
        }
        let mut band = Band::empty(4);
        assert_eq!(band.row_ranges(3).count(), 0);
        band.include(3..7);
        band.include(1..4);
        assert_eq!((band.lo, band.hi), (1, 7));
        let r: Vec<_> = band.row_ranges(2).collect();
        assert_eq!(r, vec![STRIDE..7 * STRIDE, 10 * STRIDE..16 * STRIDE]);
    }
}
