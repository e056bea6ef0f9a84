//! Streamline planes, bins and the hat basis (analyzer/README.md, Coarse-graining).
//!
//! * Planes `y_s` every `h = 0.2 d̄`; a grain of radius `r` at height `y_g`
//!   overlaps plane `y_s` with size `S_g = π(r² − (y_s − y_g)²)` in 3D (an
//!   area) or `2√(r² − (y_s − y_g)²)` in 2D (a chord). The plane size is
//!   `A = L_x L_z` (3D) or `L_x` (2D), from the header's box lengths.
//! * A bin centred at `y_b` is made of the 11 planes `y_b + k h`,
//!   `k = −5..5`, with weights `w_k = (6 − |k|)/36` (they sum to 1), so a bin
//!   is `2 d̄` wide. A grain's *bin weight* is `W_gb = Σ_k w_k S_g(y_b + k h)`.
//!   Per-volume bin fields are `[f]_b = (1/A) Σ_g f_g W_gb` (exactly the
//!   triangular mean of the planes' `[f]_s`). Per-mass bin fields are, as
//!   analyzer/README.md, Coarse-graining writes, the triangular mean of the planes' ratios
//!   `{f}_s = Σ_g f_g S_g / Σ_g S_g`, over the planes that cross a grain
//!   (the weights `w_k` of those renormalised; a plane crossing no grain has
//!   no value): `{f}_b = Σ_g f_g W̃_gb` with the per-mass weights
//!   `W̃_gb = Σ_k c_bk S_g(y_b + k h)`, `c_bk = w_k / (D_bk Σ_{k': D_bk' > 0}
//!   w_k')`, `D_bk` the plane's total slice size in the frame
//!   ([`PlaneTable`]). `Σ_g W̃_gb = 1` in a bin with a grain, so over
//!   frames `Σ_f Σ_g W̃ f / Σ_f Σ_g W̃` is the mean of the frames' bin
//!   values: the SI's "time average of" the streamline averages. A plane
//!   that only grazes one grain counts fully (its ratio is that grain's
//!   value): the definition's, negligible when planes cross many grains.
//! * Bin centres: `y_b = y_lo − d̄ + b s`, `b = 0..n`, spacing `s` (default
//!   `d̄/2`), where `[y_lo, y_hi]` is the range between the plates' inner faces
//!   (bottom: max of `y + r` over bottom-plate grains; top: min of `y − r` over
//!   top-plate grains, as the simulator defines them) or, without plates, the
//!   free grains' `[min(y − r), max(y + r)]`. **Choice**: the bin centres
//!   extend `d̄` beyond each face (the last centre is the first at or above
//!   `y_hi + d̄`) so that every free grain lies entirely inside the coarse-
//!   graining window of the bins and `s Σ_b [f]_b A` is the grain sum of
//!   `f_g V_g` up to the plane quadrature error; bins outside the gap hold
//!   fewer grains and are flagged by [`Grid::inside_gap`]. The grid is fixed
//!   from the first frame (`d̄` is the mean diameter of its free grains).
//! * Hat basis: `φ_b(y)` is the piecewise linear interpolation between bin
//!   centres, constant beyond the ends. A grain at `y` lies in interval `j`
//!   (between centres `j` and `j + 1`) at fraction `t ∈ [0, 1]` (clamped), so a
//!   profile `U(y) = Σ_b U_b φ_b(y) = U_j + t (U_{j+1} − U_j)`.

use crate::source::Frame;
use grainflow_schemas::records::kind;

/// Planes per bin.
pub const PLANES_PER_BIN: usize = 11;
/// Plane spacing in units of `d̄`.
pub const PLANE_SPACING: f64 = 0.2;
/// Bins whose weights [`Grid::window_weights_with_mass`] computes together (one
/// AVX-512 vector of doubles).
pub const WEIGHT_LANES: usize = 8;
/// Default bin spacing in units of `d̄`.
pub const DEFAULT_BIN_SPACING: f64 = 0.5;

/// Why a grid cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// The first frame has no free grain with positive radius.
    #[error("frame {frame}: no free grain with positive radius, the mean diameter is undefined")]
    NoFreeGrains {
        /// Frame index.
        frame: u64,
    },
    /// Dimension other than 2 or 3.
    #[error("frame {frame}: dimension {dim} (expected 2 or 3)")]
    Dimension {
        /// Frame index.
        frame: u64,
        /// The header's dimension.
        dim: u32,
    },
    /// Non-positive plane size or bin spacing, or an empty y range.
    #[error("bad grid: {0}")]
    Geometry(String),
}

/// The plane weights `w_k = (6 − |k|)/36`, `k = −5..5`.
pub fn plane_weights() -> [f64; PLANES_PER_BIN] {
    let mut w = [0.0; PLANES_PER_BIN];
    for (i, wi) in w.iter_mut().enumerate() {
        let k = i as i64 - 5;
        *wi = (6 - k.abs()) as f64 / 36.0;
    }
    w
}

/// The streamline geometry of a run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Grid {
    /// 2 or 3.
    pub dim: u32,
    /// Mean diameter `d̄` of the free grains of the first frame.
    pub mean_diameter: f64,
    /// Plane spacing `h = 0.2 d̄`.
    pub plane_spacing: f64,
    /// Bin spacing `s`.
    pub bin_spacing: f64,
    /// First bin centre.
    pub y_first: f64,
    /// Number of bins.
    pub n_bins: usize,
    /// Plane size `A`.
    pub plane_size: f64,
    /// Lower end of the range (bottom plate's inner face).
    pub y_lo: f64,
    /// Upper end of the range (top plate's inner face).
    pub y_hi: f64,
    /// Whether the range comes from plates.
    pub plates: bool,
    /// The common grid of every bin's planes, when there is one.
    common: Option<CommonPlanes>,
    weights: [f64; PLANES_PER_BIN],
}

/// The planes of all bins on one grid of heights `y_first + p δ`: when the
/// bin spacing and the plane spacing are whole multiples of one step `δ`
/// (`s = n_s δ`, `h = n_h δ`, to 1e-12), plane `k` of bin `b` is grid point
/// `p = n_s b + n_h (k − 5)`. At the default `s = d̄/2`, `h = d̄/5`:
/// `δ = d̄/10`, `n_s = 5`, `n_h = 2`. Overlapping bins then share planes, and
/// a frame's plane totals are sums over the grid's points, each grain's
/// slices taken once ([`Grid::add_group_grid_slices`]) rather than once for
/// every bin that holds the plane.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CommonPlanes {
    /// The step `δ`.
    pub step: f64,
    /// `n_s`: steps per bin spacing.
    pub per_bin: i64,
    /// `n_h`: steps per plane spacing.
    pub per_plane: i64,
}

/// The largest `n_s` of a [`CommonPlanes`] grid.
const MAX_STEPS_PER_BIN: i64 = 16;

impl CommonPlanes {
    /// The grid point of plane `k` (`0..11`) of bin `b`:
    /// `n_s b + n_h (k − 5)`.
    #[inline(always)]
    pub fn point(self, b: i64, k: usize) -> i64 {
        self.per_bin * b + self.per_plane * (k as i64 - 5)
    }

    /// The grid of bin spacing `s` and plane spacing `h`, if both are whole
    /// multiples of one step with `n_s ≤ 16` (the smallest such `n_s`).
    fn of(s: f64, h: f64) -> Option<Self> {
        (1..=MAX_STEPS_PER_BIN).find_map(|per_bin| {
            let per_plane = (per_bin as f64 * h / s).round() as i64;
            let step = s / per_bin as f64;
            (per_plane >= 1 && (per_plane as f64 * step - h).abs() <= 1e-12 * h).then_some(Self {
                step,
                per_bin,
                per_plane,
            })
        })
    }
}

/// `⌊x⌋` of `x ∈ [0, 2³¹)` as an index (a 32-bit truncation: no libm
/// call, no 64-bit unsigned conversion sequence).
#[inline(always)]
fn floor_index(x: f64) -> usize {
    x as i32 as usize
}

impl Grid {
    /// A grid for dimension `dim`, mean diameter `d̄`, bin spacing `s`
    /// (absolute), range `[y_lo, y_hi]` and plane size `A`.
    pub fn new(
        dim: u32,
        mean_diameter: f64,
        bin_spacing: f64,
        y_lo: f64,
        y_hi: f64,
        plane_size: f64,
        plates: bool,
    ) -> Result<Self, GridError> {
        if dim != 2 && dim != 3 {
            return Err(GridError::Dimension { frame: 0, dim });
        }
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !ok(mean_diameter) || !ok(bin_spacing) || !ok(plane_size) {
            return Err(GridError::Geometry(format!(
                "mean diameter {mean_diameter}, bin spacing {bin_spacing}, plane size {plane_size} must be positive"
            )));
        }
        if !(y_lo.is_finite() && y_hi.is_finite() && y_hi >= y_lo) {
            return Err(GridError::Geometry(format!("y range [{y_lo}, {y_hi}]")));
        }
        let y_first = y_lo - mean_diameter;
        let plane_spacing = PLANE_SPACING * mean_diameter;
        let span = y_hi - y_lo + 2.0 * mean_diameter;
        let n_bins = ((span / bin_spacing) * (1.0 - 1e-12)).ceil() as usize + 1;
        if n_bins > 1_000_000 {
            return Err(GridError::Geometry(format!("{n_bins} bins")));
        }
        Ok(Self {
            dim,
            mean_diameter,
            plane_spacing,
            bin_spacing,
            y_first,
            n_bins: n_bins.max(2),
            plane_size,
            y_lo,
            y_hi,
            plates,
            common: CommonPlanes::of(bin_spacing, plane_spacing),
            weights: plane_weights(),
        })
    }

    /// The common grid of the bins' planes, if any ([`CommonPlanes`]).
    pub fn common_planes(&self) -> Option<CommonPlanes> {
        self.common
    }

    /// Height of point `p` of the common grid `c`: `y_first + p δ`.
    #[inline(always)]
    fn grid_y(&self, c: CommonPlanes, p: i64) -> f64 {
        self.y_first + p as f64 * c.step
    }

    /// Height of plane `k` (`0..11`) of bin `b` (which may be virtual):
    /// `y_b + (k − 5) h`, computed as the common grid's point when there is
    /// one, so that every route (the plane totals on the grid, the window
    /// weights, the references) takes the same height for the same plane.
    #[inline]
    pub fn plane_y(&self, b: i64, k: usize) -> f64 {
        match self.common {
            Some(c) => self.grid_y(c, c.point(b, k)),
            None => {
                self.y_first + b as f64 * self.bin_spacing + (k as f64 - 5.0) * self.plane_spacing
            }
        }
    }

    /// The grid of a run from its first frame; `bin_spacing` in units of `d̄`.
    pub fn from_frame(frame: &Frame<'_>, bin_spacing: f64) -> Result<Self, GridError> {
        let h = frame.header;
        let dim = h.dim;
        if dim != 2 && dim != 3 {
            return Err(GridError::Dimension {
                frame: h.frame_index,
                dim,
            });
        }
        let (mut n, mut dsum) = (0usize, 0.0);
        let (mut gmin, mut gmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut bot, mut top) = (f64::NEG_INFINITY, f64::INFINITY);
        for g in frame.grains {
            let y = g.position[1];
            match g.kind {
                kind::FREE if g.radius > 0.0 => {
                    n += 1;
                    dsum += 2.0 * g.radius;
                    gmin = gmin.min(y - g.radius);
                    gmax = gmax.max(y + g.radius);
                }
                kind::BOTTOM_PLATE => bot = bot.max(y + g.radius),
                kind::TOP_PLATE => top = top.min(y - g.radius),
                _ => {}
            }
        }
        if n == 0 {
            return Err(GridError::NoFreeGrains {
                frame: h.frame_index,
            });
        }
        let d = dsum / n as f64;
        let plates = bot.is_finite() && top.is_finite() && top > bot;
        let (lo, hi) = if plates { (bot, top) } else { (gmin, gmax) };
        let area = if dim == 3 {
            h.box_lengths[0] * h.box_lengths[2]
        } else {
            h.box_lengths[0]
        };
        Self::new(dim, d, bin_spacing * d, lo, hi, area, plates)
    }

    /// Centre of bin `b`.
    #[inline]
    pub fn bin_centre(&self, b: usize) -> f64 {
        self.y_first + b as f64 * self.bin_spacing
    }

    /// Whether bin `b`'s centre lies between the faces.
    pub fn inside_gap(&self, b: usize) -> bool {
        let y = self.bin_centre(b);
        y >= self.y_lo - 1e-12 && y <= self.y_hi + 1e-12
    }

    /// Whether bin `b` is in the bulk: the middle half of the range,
    /// `y_lo + L/4 ≤ y_b ≤ y_hi − L/4` with `L = y_hi − y_lo`.
    pub fn is_bulk(&self, b: usize) -> bool {
        let q = 0.25 * (self.y_hi - self.y_lo);
        let y = self.bin_centre(b);
        y >= self.y_lo + q - 1e-12 && y <= self.y_hi - q + 1e-12
    }

    /// Grain volume `V_g` (area in 2D).
    #[inline]
    pub fn volume(&self, r: f64) -> f64 {
        if self.dim == 3 {
            Self::volume_in::<3>(r)
        } else {
            Self::volume_in::<2>(r)
        }
    }

    /// [`Grid::volume`] for a dimension fixed at compile time.
    #[inline(always)]
    pub fn volume_in<const DIM: u32>(r: f64) -> f64 {
        if DIM == 3 {
            4.0 / 3.0 * std::f64::consts::PI * r * r * r
        } else {
            std::f64::consts::PI * r * r
        }
    }

    /// Overlap size `S_g` of a grain of radius `r` with a plane at distance
    /// `dy` from its centre (0 when the plane misses the grain).
    #[inline]
    pub fn slice_size(&self, r: f64, dy: f64) -> f64 {
        let s2 = r * r - dy * dy;
        if s2 <= 0.0 {
            0.0
        } else if self.dim == 3 {
            std::f64::consts::PI * s2
        } else {
            2.0 * s2.sqrt()
        }
    }

    /// The reduced slice size `s̃ = S_g/π` (3D) or `S_g/2` (2D) of a grain
    /// with radius² `r2` and a plane at distance `d` (0 when it misses):
    /// the per-mass weights are ratios of slice sizes, in which the factor
    /// cancels.
    #[inline(always)]
    fn reduced_slice<const DIM: u32>(r2: f64, d: f64) -> f64 {
        let s2 = (r2 - d * d).max(0.0);
        if DIM == 3 {
            s2
        } else {
            s2.sqrt()
        }
    }

    /// Adds the reduced slice sizes ([`PlaneTable`]) of a group of grains
    /// with the 11 planes of each of the `len` consecutive bins from
    /// `first` (a window they share) to the plane totals `totals`:
    /// `grains` holds each one's height and radius, `heights` the planes'
    /// ([`PlaneTable::heights`]). Each group of [`WEIGHT_LANES`] bins sums
    /// the grains' slices in registers (in the order the grains come) and
    /// adds the sums to `totals` once.
    #[inline(always)]
    pub fn add_group_plane_slices<const DIM: u32>(
        &self,
        first: i64,
        len: usize,
        grains: &[[f64; 2]],
        heights: &PlaneTable,
        totals: &mut PlaneTable,
    ) {
        for group in 0..len.div_ceil(WEIGHT_LANES) {
            let b0 = first + (group * WEIGHT_LANES) as i64;
            let ys: [[f64; WEIGHT_LANES]; PLANES_PER_BIN] =
                std::array::from_fn(|k| *heights.lanes(k, b0));
            let mut acc = [[0.0; WEIGHT_LANES]; PLANES_PER_BIN];
            for &[y, r] in grains {
                let r2 = r * r;
                // The 11 planes written out (not a loop, which the compiler
                // would vectorise across the planes with gathers and
                // scatters of `acc`, rather than across the lanes).
                macro_rules! planes {
                    ($($k:literal)*) => {$(
                        for q in 0..WEIGHT_LANES {
                            acc[$k][q] += Self::reduced_slice::<DIM>(r2, ys[$k][q] - y);
                        }
                    )*};
                }
                const { assert!(PLANES_PER_BIN == 11) };
                planes!(0 1 2 3 4 5 6 7 8 9 10);
            }
            for (k, a) in acc.iter().enumerate() {
                for (t, x) in totals.lanes_mut(k, b0).iter_mut().zip(a) {
                    *t += x;
                }
            }
        }
    }

    /// Adds the reduced slice sizes of a group of grains (height and
    /// radius each) with the points `p0 .. p0 + totals.len()` of the common
    /// grid `c` ([`CommonPlanes`]) to `totals` (one value a point, a whole
    /// number of [`WEIGHT_LANES`]): each group of points sums the grains'
    /// slices in registers, in the order the grains come, and adds the sums
    /// once. The heights are [`Grid::plane_y`]'s, point for point.
    #[inline(always)]
    pub fn add_group_grid_slices<const DIM: u32>(
        &self,
        c: CommonPlanes,
        p0: i64,
        grains: &[[f64; 2]],
        totals: &mut [f64],
    ) {
        for (group, out) in totals.chunks_exact_mut(WEIGHT_LANES).enumerate() {
            let q0 = p0 + (group * WEIGHT_LANES) as i64;
            let ys: [f64; WEIGHT_LANES] = std::array::from_fn(|q| self.grid_y(c, q0 + q as i64));
            let mut acc = [0.0; WEIGHT_LANES];
            for &[y, r] in grains {
                let r2 = r * r;
                for q in 0..WEIGHT_LANES {
                    acc[q] += Self::reduced_slice::<DIM>(r2, ys[q] - y);
                }
            }
            for (t, x) in out.iter_mut().zip(&acc) {
                *t += x;
            }
        }
    }

    /// The bin weights of a grain of radius `r` at height `y` for the
    /// `out.len()` consecutive bins from `first` (which may lie outside the
    /// grid: such bins are virtual, with centres continuing the grid's; 0 for
    /// a bin whose planes miss the grain): into `out` the per-volume weights
    /// `W_gb = Σ_k w_k S_g(y_b + k h)`, into `out_mass` the per-mass weights
    /// `W̃_gb = Σ_k c_bk s̃_g(y_b + k h)` with the frame's plane
    /// coefficients `c_bk` ([`PlaneTable::set_coefficients`]), the planes at
    /// the heights of `heights` ([`PlaneTable::heights`]). `DIM` is the
    /// grid's dimension, fixed at compile time.
    ///
    /// The bins are taken [`WEIGHT_LANES`] at a time with the slice size
    /// written branch-free (`max(r² − d², 0)`, times `π` in 3D, `2√·` in
    /// 2D), so the compiler evaluates all lanes of a window in one vector
    /// (eight bins in one AVX-512 register). The same code, in the same
    /// order, runs in every instruction-set build.
    #[inline(always)]
    pub fn window_weights_with_mass<const DIM: u32>(
        &self,
        first: i64,
        y: f64,
        r: f64,
        heights: &PlaneTable,
        coefficients: &PlaneTable,
        out: &mut [f64],
        out_mass: &mut [f64],
    ) {
        debug_assert_eq!(DIM, self.dim);
        debug_assert_eq!(out.len(), out_mass.len());
        let r2 = r * r;
        for (group, (lanes, lanes_mass)) in out
            .chunks_mut(WEIGHT_LANES)
            .zip(out_mass.chunks_mut(WEIGHT_LANES))
            .enumerate()
        {
            let b0 = first + (group * WEIGHT_LANES) as i64;
            let mut acc = [0.0; WEIGHT_LANES];
            let mut acc_mass = [0.0; WEIGHT_LANES];
            for (k, &wk) in self.weights.iter().enumerate() {
                let (yk, ck) = (heights.lanes(k, b0), coefficients.lanes(k, b0));
                for q in 0..WEIGHT_LANES {
                    let d = yk[q] - y;
                    let s = Self::reduced_slice::<DIM>(r2, d);
                    if DIM == 3 {
                        acc[q] += wk * s;
                    } else {
                        acc[q] += wk * (2.0 * s);
                    }
                    acc_mass[q] += ck[q] * s;
                }
            }
            if DIM == 3 {
                for a in acc.iter_mut() {
                    *a *= std::f64::consts::PI;
                }
            }
            // Whole groups as fixed-size copies (a vector store each, not
            // a call to `memcpy`), only a window's last, partial group as a
            // slice copy.
            if let (Ok(l), Ok(lm)) = (
                <&mut [f64; WEIGHT_LANES]>::try_from(&mut *lanes),
                <&mut [f64; WEIGHT_LANES]>::try_from(&mut *lanes_mass),
            ) {
                *l = acc;
                *lm = acc_mass;
            } else {
                lanes.copy_from_slice(&acc[..lanes.len()]);
                lanes_mass.copy_from_slice(&acc_mass[..lanes_mass.len()]);
            }
        }
    }

    /// The direct 11-plane sum of one bin weight (the reference of
    /// [`Grid::window_weights_with_mass`]).
    pub fn bin_weight_direct(&self, b: usize, y: f64, r: f64) -> f64 {
        let mut w = 0.0;
        for (i, wk) in self.weights.iter().enumerate() {
            let ys = self.plane_y(b as i64, i);
            w += wk * self.slice_size(r, ys - y);
        }
        w
    }

    /// The hat-basis interval `j` and fraction `t ∈ [0, 1]` of height `y`.
    #[inline(always)]
    pub fn interval(&self, y: f64) -> (usize, f64) {
        let x = (y - self.y_first) / self.bin_spacing;
        let last = self.n_bins - 2;
        if x.is_nan() || x <= 0.0 {
            return (0, 0.0);
        }
        if x >= (last + 1) as f64 {
            return (last, 1.0);
        }
        let j = floor_index(x);
        (j, (x - j as f64).min(1.0))
    }

    /// A profile given on the bin centres evaluated at `y` (hat basis).
    #[inline(always)]
    pub fn interpolate(&self, nodes: &[[f64; 3]], y: f64) -> [f64; 3] {
        let (j, t) = self.interval(y);
        Self::interpolate_at(nodes, j, t)
    }

    /// A profile given on the bin centres evaluated in interval `j` at
    /// fraction `t` (the hat basis, [`Grid::interval`]'s output).
    #[inline(always)]
    pub fn interpolate_at(nodes: &[[f64; 3]], j: usize, t: f64) -> [f64; 3] {
        let (a, b) = (nodes[j], nodes[j + 1]);
        [
            a[0] + t * (b[0] - a[0]),
            a[1] + t * (b[1] - a[1]),
            a[2] + t * (b[2] - a[2]),
        ]
    }
}

/// Per-plane values of every bin, `[k][b]` (plane `k = 0..11` of bin `b`,
/// at `y_b + (k − 5) h`), with room for the virtual bins a grain's window
/// may reach below bin 0 and above the last: the frame's plane totals
/// `D_bk = Σ_g s̃_g` and, from them, the per-mass coefficients
/// ([`PlaneTable::set_coefficients`]).
#[derive(Clone, Debug, Default)]
pub struct PlaneTable {
    values: Vec<f64>,
    /// Bins per plane row, virtual ones included.
    stride: usize,
    /// Virtual bins below bin 0.
    below: usize,
    /// Real bins.
    bins: usize,
}

impl PlaneTable {
    /// A zero table for `bins` bins and windows reaching `below` bins below
    /// bin 0 and `above` above the last (plus one lane group).
    pub fn new(bins: usize, below: usize, above: usize) -> Self {
        let stride = below + bins + above + WEIGHT_LANES;
        Self {
            values: vec![0.0; PLANES_PER_BIN * stride],
            stride,
            below,
            bins,
        }
    }

    /// The planes' heights [`Grid::plane_y`] of `grid`'s bins and the
    /// virtual ones of [`PlaneTable::new`]`(grid.n_bins, below, above)`.
    pub fn heights(grid: &Grid, below: usize, above: usize) -> Self {
        let mut t = Self::new(grid.n_bins, below, above);
        for k in 0..PLANES_PER_BIN {
            for col in 0..t.stride {
                t.values[k * t.stride + col] = grid.plane_y(col as i64 - below as i64, k);
            }
        }
        t
    }

    /// Adds to the real bins' planes the totals of the common grid `c`
    /// ([`CommonPlanes`]): `points[i]` is point `i + p0`'s.
    pub fn add_grid_totals(&mut self, c: CommonPlanes, points: &[f64], p0: i64) {
        for b in 0..self.bins as i64 {
            for k in 0..PLANES_PER_BIN {
                let p = c.point(b, k) - p0;
                let i = self.start(k, b);
                let p = usize::try_from(p).ok().filter(|&p| p < points.len());
                self.values[i] += points[p.expect("plane of a real bin outside the grid's points")];
            }
        }
    }

    /// Zeroes every value.
    pub fn clear(&mut self) {
        self.values.iter_mut().for_each(|x| *x = 0.0);
    }

    #[inline(always)]
    fn start(&self, k: usize, b0: i64) -> usize {
        // Checked in every build: a column past a row's end would read the
        // next plane's row instead of failing.
        let col = b0 + self.below as i64;
        assert!(
            k < PLANES_PER_BIN && col >= 0 && col as usize + WEIGHT_LANES <= self.stride,
            "plane {k} of bin {b0} outside the plane table"
        );
        k * self.stride + col as usize
    }

    /// The [`WEIGHT_LANES`] values of plane `k` of the bins from `b0`.
    #[inline(always)]
    pub fn lanes(&self, k: usize, b0: i64) -> &[f64; WEIGHT_LANES] {
        let i = self.start(k, b0);
        #[allow(unsafe_code)]
        // SAFETY: `start` checked `k < PLANES_PER_BIN` and that the lanes
        // end inside row `k`, and `values` holds exactly
        // `PLANES_PER_BIN · stride` values (set in `new`, never resized), so
        // `i + WEIGHT_LANES ≤ (k + 1) · stride ≤ values.len()`.
        unsafe {
            &*self.values.as_ptr().add(i).cast::<[f64; WEIGHT_LANES]>()
        }
    }

    /// [`PlaneTable::lanes`], mutable.
    #[inline(always)]
    pub fn lanes_mut(&mut self, k: usize, b0: i64) -> &mut [f64; WEIGHT_LANES] {
        let i = self.start(k, b0);
        #[allow(unsafe_code)]
        // SAFETY: as in `lanes`; the borrow of `self` is exclusive.
        unsafe {
            &mut *self
                .values
                .as_mut_ptr()
                .add(i)
                .cast::<[f64; WEIGHT_LANES]>()
        }
    }

    /// The value of plane `k` of bin `b` (`b` may be virtual).
    pub fn get(&self, k: usize, b: i64) -> f64 {
        self.values[self.start(k, b)]
    }

    /// Turns the plane totals `D_bk` of `totals` into the per-mass
    /// coefficients `c_bk = w_k / (D_bk Σ_{k': D_bk' > 0} w_k')` of the real
    /// bins (0 for an empty plane, and for every virtual bin), so that a
    /// grain's per-mass weight `W̃_gb = Σ_k c_bk s̃_g(y_b + k h)` sums over
    /// the grains to 1 in every bin with a grain: the bin's per-mass value
    /// `Σ_g W̃_gb f_g` is the triangular-weighted mean of its planes'
    /// `{f}_s = Σ_g f_g S_g / Σ_g S_g` (analyzer/README.md, Coarse-graining), over the planes that
    /// cross a grain.
    pub fn set_coefficients(&mut self, totals: &PlaneTable, weights: &[f64; PLANES_PER_BIN]) {
        debug_assert_eq!(self.values.len(), totals.values.len());
        self.clear();
        for b in 0..self.bins as i64 {
            let filled: f64 = (0..PLANES_PER_BIN)
                .filter(|&k| totals.get(k, b) > 0.0)
                .map(|k| weights[k])
                .sum();
            for k in 0..PLANES_PER_BIN {
                let d = totals.get(k, b);
                if d > 0.0 {
                    let i = self.start(k, b);
                    self.values[i] = weights[k] / (d * filled);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_and_are_triangular() {
        let w = plane_weights();
        let s: f64 = w.iter().sum();
        assert!((s - 1.0).abs() < 1e-15, "{s}");
        assert_eq!(w[5], 6.0 / 36.0);
        assert_eq!(w[0], 1.0 / 36.0);
    }

    #[test]
    fn bins_share_a_grid_of_planes_when_the_spacings_are_commensurate() {
        // s/h = n_s/n_h in lowest terms with n_s ≤ 16, checked against
        // the spacings' ratios worked out by hand; 0.37/0.2 = 37/20 and a
        // spacing off by 1e-9 have none.
        for (s, expected) in [
            (0.5, Some((5, 2))),
            (0.25, Some((5, 4))),
            (0.3, Some((3, 2))),
            (0.45, Some((9, 4))),
            (1.0, Some((5, 1))),
            (0.2, Some((1, 1))),
            (0.37, None),
            (0.5 + 1e-9, None),
        ] {
            let g = Grid::new(3, 1.3, s * 1.3, 0.0, 10.0, 1.0, true).unwrap();
            let c = g.common_planes();
            assert_eq!(c.map(|c| (c.per_bin, c.per_plane)), expected, "s = {s}");
            for b in -4..g.n_bins as i64 + 4 {
                for k in 0..PLANES_PER_BIN {
                    let by_definition =
                        g.y_first + b as f64 * g.bin_spacing + (k as f64 - 5.0) * g.plane_spacing;
                    assert!(
                        (g.plane_y(b, k) - by_definition).abs() < 1e-12,
                        "s = {s}, bin {b}, plane {k}"
                    );
                }
            }
            // At the default spacing bin b's plane k is bin b + 2's plane
            // k − 5, at the very same height.
            if s == 0.5 {
                for b in -4..g.n_bins as i64 {
                    for k in 5..PLANES_PER_BIN {
                        assert_eq!(g.plane_y(b, k), g.plane_y(b + 2, k - 5));
                    }
                }
            }
        }
    }

    #[test]
    fn interval_is_clamped_and_interpolates_linearly() {
        let g = Grid::new(3, 1.0, 0.5, 0.0, 4.0, 1.0, true).unwrap();
        assert_eq!(g.y_first, -1.0);
        assert!(g.bin_centre(g.n_bins - 1) >= 5.0 - 1e-12);
        assert_eq!(g.interval(-3.0), (0, 0.0));
        assert_eq!(g.interval(100.0), (g.n_bins - 2, 1.0));
        let nodes: Vec<[f64; 3]> = (0..g.n_bins)
            .map(|b| [2.0 * g.bin_centre(b) + 1.0, 0.0, 0.0])
            .collect();
        let u = g.interpolate(&nodes, 1.3);
        assert!((u[0] - 3.6).abs() < 1e-12, "{u:?}");
    }

    /// Every bin's per-volume weight by [`Grid::window_weights_with_mass`]
    /// over the whole grid (the per-mass weights, from zero coefficients,
    /// are not looked at).
    fn all_weights(g: &Grid, y: f64, r: f64) -> Vec<f64> {
        let coefficients = PlaneTable::new(g.n_bins, 0, 0);
        let heights = PlaneTable::heights(g, 0, 0);
        let mut out = vec![0.0; g.n_bins];
        let mut mass = vec![0.0; g.n_bins];
        if g.dim == 3 {
            g.window_weights_with_mass::<3>(0, y, r, &heights, &coefficients, &mut out, &mut mass);
        } else {
            g.window_weights_with_mass::<2>(0, y, r, &heights, &coefficients, &mut out, &mut mass);
        }
        out
    }

    #[test]
    fn vector_bin_weights_equal_the_direct_plane_sums() {
        // Independent reference: the 11-plane sum of slice sizes, bin by
        // bin, over 2000 random heights and radii (tolerance 1e-12 of the
        // grain's largest slice), and zero for every bin outside the range.
        let mut rng = crate::test_rng::Rng::new(11);
        for dim in [2, 3] {
            let g = Grid::new(dim, 1.0, 0.5, 0.0, 10.0, 1.0, true).unwrap();
            for _ in 0..2000 {
                let y = -2.0 + 14.0 * rng.uniform();
                let r = 0.05 + 0.9 * rng.uniform();
                let out = all_weights(&g, y, r);
                let scale = g.slice_size(r, 0.0);
                for b in 0..g.n_bins {
                    let direct = g.bin_weight_direct(b, y, r);
                    let fast = out[b];
                    assert!(
                        (fast - direct).abs() <= 1e-12 * scale,
                        "dim {dim} y {y} r {r} bin {b}: {fast} vs {direct}"
                    );
                }
            }
        }
    }

    #[test]
    fn bin_weight_of_a_grain_integrates_to_its_volume_on_average() {
        // Σ_b s W_gb averaged over the grain's offset equals V_g; for a
        // single position it is within the plane quadrature error (few %).
        for dim in [2, 3] {
            let g = Grid::new(dim, 1.0, 0.5, 0.0, 10.0, 1.0, true).unwrap();
            let r = 0.5;
            let m = 400;
            let mut mean = 0.0;
            for i in 0..m {
                let y = 4.0 + g.bin_spacing * i as f64 / m as f64;
                let out = all_weights(&g, y, r);
                let s: f64 = out.iter().map(|&w| w * g.bin_spacing).sum();
                assert!((s / g.volume(r) - 1.0).abs() < 0.05, "dim {dim} {s}");
                mean += s / m as f64;
            }
            // Offset average: exact up to aliasing of a kinked periodic
            // function sampled at 400 points (tolerance 1e-4).
            assert!((mean / g.volume(r) - 1.0).abs() < 1e-4, "dim {dim} {mean}");
        }
    }
}
