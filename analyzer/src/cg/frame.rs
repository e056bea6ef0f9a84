//! One frame's coarse-graining (analyzer/README.md, Coarse-graining): its grain records turned into
//! moment rows per (bin, interval) ([`crate::cg::moments`]) and into the
//! frame's per-bin sums and own velocity profile.
//!
//! Two passes over the records, each compiled for the CPU's instruction
//! set ([`crate::cg::isa`]): the pre-pass ([`pre_pass`]: every free grain's
//! interval and fraction, each chunk of records sorted by interval, the
//! frame's plane totals and per-mass plane coefficients), then the moment
//! pass ([`moment_pass`]: each grain's unit moments times its bin weights,
//! added tile by tile into the rows of its interval by the
//! register-blocked [`accumulate`]). [`frame_sums`] reads the rows back
//! into the frame's bin sums. The accumulation over frames is
//! [`crate::stats::ensemble`]'s.

use crate::cg::band::Band;
use crate::cg::isa::dispatched;
use crate::cg::moments::*;
use crate::cg::streamlines::{plane_weights, CommonPlanes, PlaneTable, WEIGHT_LANES};
use crate::cg::{GrainTerms, Grid};
use crate::source::Frame;
use grainflow_schemas::records::kind;

/// Rows of the accumulator blocks of [`accumulate`].
pub(crate) const ACC_ROWS: usize = 4;
/// Grains are sorted by interval in chunks of this many records, so that a
/// chunk's records stay in the L2 cache while its intervals are visited.
pub(crate) const CHUNK: usize = 4096;
/// Grains of one interval whose units and weights are formed, then added,
/// together: a tile of units (512 bytes a grain) and weights stays in the
/// L1 cache while the accumulator blocks pass over it.
pub(crate) const TILE: usize = 32;
/// Per-frame scratch of the moment pass.
#[derive(Clone, Debug, Default)]
pub(crate) struct Scratch {
    /// Interval of each record (`u32::MAX`: not a free grain).
    key: Vec<u32>,
    /// Interval fraction `t` of each record.
    t: Vec<f64>,
    /// Largest free-grain radius of each chunk.
    chunk_radius: Vec<f64>,
    /// Per chunk of [`CHUNK`] records, the start of each interval's grains
    /// in the chunk's part of `order` (`intervals + 1` entries a chunk).
    start: Vec<u32>,
    /// Next free place of each interval in `order` (the sort's cursor).
    fill: Vec<u32>,
    /// Per chunk, its free grains' record indices (within the chunk)
    /// sorted by interval, at the chunk's own records' places.
    order: Vec<u32>,
    /// Height and radius of the grains of one interval whose slices are
    /// summed on the common grid of the planes.
    on_grid: Vec<[f64; 2]>,
    /// Unit moments of one tile of an interval's grains.
    units: Vec<[f64; STRIDE]>,
    /// Window weights of one interval's grains: per grain `window` weights
    /// `W`, then `window` per-mass weights `W̃`.
    weights: Vec<f64>,
    /// Height and radius of the grains of one interval whose slices are
    /// summed bin by bin: all of them without a common grid of the planes,
    /// else those of an end interval that lie beyond the grid.
    by_bins: Vec<[f64; 2]>,
    /// The planes' heights ([`PlaneTable::heights`]).
    plane_heights: PlaneTable,
    /// The frame's plane totals `D_bk`.
    plane_totals: PlaneTable,
    /// With a common grid of the planes ([`CommonPlanes`]), the frame's
    /// totals of its points from [`Scratch::grid_first`] on.
    grid_totals: Vec<f64>,
    /// The common grid's point of `grid_totals[0]`.
    grid_first: i64,
    /// The frame's per-mass plane coefficients `c_bk`.
    plane_coefficients: PlaneTable,
}

impl Scratch {
    /// The scratch of an accumulator on `grid` whose rows have the half
    /// band `half_band`, for grains up to radius `radius_bound`.
    pub(crate) fn new(grid: &Grid, half_band: usize, radius_bound: f64) -> Self {
        let n = grid.n_bins;
        let points = grid_points(grid, radius_bound);
        Scratch {
            plane_heights: PlaneTable::heights(grid, half_band, half_band + 8),
            plane_totals: PlaneTable::new(n, half_band, half_band + 8),
            plane_coefficients: PlaneTable::new(n, half_band, half_band + 8),
            grid_totals: vec![0.0; points.map_or(0, |(_, len)| len)],
            grid_first: points.map_or(0, |(first, _)| first),
            ..Scratch::default()
        }
    }

    /// The largest free-grain radius of the last pre-pass (`None` before
    /// one).
    #[cfg_attr(not(feature = "timing"), allow(dead_code))]
    pub(crate) fn largest_radius(&self) -> Option<f64> {
        self.chunk_radius.iter().copied().reduce(f64::max)
    }
}

/// A frame's per-bin sums and its own velocity profile from its moment
/// rows (moments of velocities shifted by `shift`): `ΣW`, `ΣWρ`, `ΣW σ`,
/// `ΣW χ/V`, and `⟨u⟩_b = R_b + Σ_j [ΣW v + (R_j − R_b) ΣW + (R_{j+1} − R_j)
/// ΣW t] / ΣW` and `⟨ω⟩_b = Σ_j ΣW ω / ΣW` (0 where the bin holds no grain;
/// per-mass weights `W̃`).
pub(crate) fn frame_sums(
    moments: &[f64],
    shift: &[[f64; 3]],
    band: Band,
    bins: &mut [[f64; BIN_SUMS]],
    profile: &mut [[f64; 3]],
    spin: &mut [[f64; 3]],
) {
    let n = bins.len();
    for b in 0..n {
        let mut x = [0.0; BIN_SUMS];
        let mut num = [0.0; 3];
        let mut num_w = [0.0; 3];
        for (j, row) in band.bin_rows(b, n) {
            let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
            let (w0, w1) = (m[MASS_T], m[MASS_T + 1]);
            x[B_MASS] += w0;
            x[B_W] += m[VOLUME];
            x[B_RHO] += m[MASS_RHO];
            for i in 0..3 {
                num_w[i] += m[MASS_W + i];
                num[i] += m[MASS_V + i]
                    + (shift[j][i] - shift[b][i]) * w0
                    + (shift[j + 1][i] - shift[j][i]) * w1;
                x[B_SIGMA + 3 * i + 1] += m[SIGMA_Y + i];
            }
            for (k, &c) in SIGMA_OTHER.iter().enumerate() {
                x[B_SIGMA + c] += m[SIGMA_REST + k];
            }
            x[B_CHI] += m[CHI];
        }
        let w = x[B_MASS];
        profile[b] = if w > 0.0 {
            [
                shift[b][0] + num[0] / w,
                shift[b][1] + num[1] / w,
                shift[b][2] + num[2] / w,
            ]
        } else {
            [0.0; 3]
        };
        spin[b] = if w > 0.0 {
            num_w.map(|s| s / w)
        } else {
            [0.0; 3]
        };
        bins[b] = x;
    }
}

/// How far the grains of one interval reach, for a chunk whose largest
/// free radius is `r_max`: a grain of interval `j` reaches the bins
/// `j − f ..= j + 1 + f`, `f = ⌊(d̄ + r_max)/s + 10⁻⁹⌋`, so its window of
/// the moment pass is `2f + 2` rows rounded up to whole accumulator blocks.
/// The margin keeps in the window a bin whose outermost plane a grain meets
/// by rounding alone: where `(d̄ + r_max)/s` is a whole number computed a
/// little below it, or a grain a little below `y_j` is counted in interval
/// `j`. Such a plane may be a grid point that bins inside the window share
/// ([`CommonPlanes`]), whose total then holds the grain's slice, so the
/// moment pass must weigh the grain in that bin too (or its per-mass
/// weights would not sum to 1). Returns `(f, window)`.
#[inline(always)]
pub(crate) fn reach(grid: &Grid, r_max: f64) -> (usize, usize) {
    let f = ((grid.mean_diameter + r_max) / grid.bin_spacing + 1e-9) as usize;
    (f, (2 * f + 2).next_multiple_of(ACC_ROWS))
}

/// The points of the common grid of `grid`'s planes ([`CommonPlanes`])
/// that an interval's grains reach, for grains up to radius `r_max`:
/// `(e, lanes)`, the window of interval `j` being the `lanes` points from
/// `n_s j − e` (`e` steps beyond `r_max`, and one more; a whole number of
/// [`WEIGHT_LANES`]).
#[inline(always)]
fn grid_reach(c: CommonPlanes, r_max: f64) -> (i64, usize) {
    let e = (r_max / c.step).ceil() as i64 + 1;
    (
        e,
        ((c.per_bin + 2 * e + 1) as usize).next_multiple_of(WEIGHT_LANES),
    )
}

/// The first point and the number of points of [`Scratch::grid_totals`]
/// for grains up to radius `radius_bound` (`None`: no common grid): every
/// interval's window and every plane of a real bin.
fn grid_points(grid: &Grid, radius_bound: f64) -> Option<(i64, usize)> {
    let c = grid.common_planes()?;
    let (e, _) = grid_reach(c, radius_bound);
    // The planes of the real bins reach 5 n_h = d̄/δ ≤ e points beyond the
    // first and the last bin centre (radius_bound ≥ d̄).
    let first = -e.max(5 * c.per_plane);
    // A window of interval j ends before n_s (j + 1) + e' + 8 for its
    // chunk's e' ≤ e.
    let last = c.per_bin * (grid.n_bins as i64 - 1) + e.max(5 * c.per_plane) + WEIGHT_LANES as i64;
    Some((first, (last - first) as usize))
}

dispatched! {
/// The pass over the grain records that the moment passes need first: every
/// free grain's interval and fraction (its key), each chunk's records
/// sorted by interval (a counting sort), the largest free radius of each
/// chunk, and the frame's plane totals, from which the per-mass plane
/// coefficients follow (the per-mass weights need them before any grain's
/// moments): the slices of an interval's grains with the planes of the bins
/// they reach, j − f ..= j + 1 + f for the chunk's largest grain
/// ([`reach`]), summed in registers; with a common grid of the planes
/// ([`CommonPlanes`]) the slices with the grid's points the interval's
/// grains reach ([`grid_reach`]), each taken once, from which the bins'
/// totals are read at the end. The same
/// pass checks the records against the contact loop's id map
/// ([`GrainTerms::map_fits`]). Returns whether the map fits, or the id and
/// radius of a free grain over the radius bound.
pub(crate) fn pre_pass / pre_pass_isa(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    radius_bound: f64,
    scratch: &mut Scratch,
) -> Result<bool, (u32, f64)> {
    if grid.dim == 3 {
        pre_pass_in::<3>(grid, frame, terms, radius_bound, scratch)
    } else {
        pre_pass_in::<2>(grid, frame, terms, radius_bound, scratch)
    }
}
}

/// [`pre_pass`] in dimension `DIM` (the grid's), fixed at compile time.
#[inline(always)]
fn pre_pass_in<const DIM: u32>(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    radius_bound: f64,
    sc: &mut Scratch,
) -> Result<bool, (u32, f64)> {
    let intervals = grid.n_bins - 1;
    let mut fits = terms.map_len() == frame.grains.len();
    sc.plane_totals.clear();
    sc.grid_totals.iter_mut().for_each(|x| *x = 0.0);
    sc.key.clear();
    sc.t.clear();
    sc.chunk_radius.clear();
    sc.start.clear();
    sc.order.clear();
    sc.order.resize(frame.grains.len(), 0);
    for (c, chunk) in frame.grains.chunks(CHUNK).enumerate() {
        let base = c * CHUNK;
        let mut r_max: f64 = 0.0;
        let s0 = sc.start.len();
        sc.start.resize(s0 + intervals + 1, 0);
        for (i, g) in chunk.iter().enumerate() {
            fits &= terms.map_fits(base + i, g);
            if g.kind == kind::FREE && g.radius > 0.0 {
                if g.radius > radius_bound {
                    return Err((g.id, g.radius));
                }
                r_max = r_max.max(g.radius);
                let (j, t) = grid.interval(g.position[1]);
                sc.key.push(j as u32);
                sc.t.push(t);
                sc.start[s0 + j + 1] += 1;
            } else {
                sc.key.push(u32::MAX);
                sc.t.push(0.0);
            }
        }
        sc.chunk_radius.push(r_max);
        // The chunk's records by interval (a counting sort).
        let start = &mut sc.start[s0..];
        for j in 0..intervals {
            start[j + 1] += start[j];
        }
        sc.fill.clear();
        sc.fill.extend_from_slice(&start[..intervals]);
        let order = &mut sc.order[base..base + chunk.len()];
        for (i, &key) in sc.key[base..].iter().enumerate() {
            if key != u32::MAX {
                let f = &mut sc.fill[key as usize];
                order[*f as usize] = i as u32;
                *f += 1;
            }
        }
        // The plane totals, interval by interval: its grains share the
        // window of the moment pass (bins j − f ..= j + 1 + f for the
        // chunk's largest grain, `reach`), whose planes hold all their
        // slices. With a common grid of the planes, the slices with the
        // interval's window of grid points instead; only grains of the end
        // intervals beyond the grid (clamped into them) take the bins'
        // planes.
        let (f, _) = reach(grid, r_max);
        let common = grid.common_planes().map(|c| (c, grid_reach(c, r_max)));
        for j in 0..intervals {
            let (a, b) = (start[j] as usize, start[j + 1] as usize);
            if a == b {
                continue;
            }
            sc.on_grid.clear();
            sc.by_bins.clear();
            let grains = order[a..b].iter().map(|&i| {
                let g = &chunk[i as usize];
                [g.position[1], g.radius]
            });
            match common {
                // No common grid: every grain takes the bins' planes.
                None => sc.by_bins.extend(grains),
                Some((c, (e, lanes))) => {
                    let p0 = c.per_bin * j as i64 - e;
                    if j == 0 || j + 1 == intervals {
                        // The window covers [y_j − (e − 1)δ, y_{j+1} + (e − 1)δ]
                        // and more: a grain within half a step of the
                        // interval has its slices in it.
                        let (lo, hi) = (
                            grid.bin_centre(j) - 0.5 * c.step,
                            grid.bin_centre(j + 1) + 0.5 * c.step,
                        );
                        for [y, r] in grains {
                            if y >= lo && y <= hi {
                                sc.on_grid.push([y, r]);
                            } else {
                                sc.by_bins.push([y, r]);
                            }
                        }
                    } else {
                        sc.on_grid.extend(grains);
                    }
                    let at = (p0 - sc.grid_first) as usize;
                    grid.add_group_grid_slices::<DIM>(
                        c,
                        p0,
                        &sc.on_grid,
                        &mut sc.grid_totals[at..at + lanes],
                    );
                }
            }
            if !sc.by_bins.is_empty() {
                grid.add_group_plane_slices::<DIM>(
                    j as i64 - f as i64,
                    2 * f + 2,
                    &sc.by_bins,
                    &sc.plane_heights,
                    &mut sc.plane_totals,
                );
            }
        }
    }
    if let Some(c) = grid.common_planes() {
        sc.plane_totals
            .add_grid_totals(c, &sc.grid_totals, sc.grid_first);
    }
    sc.plane_coefficients
        .set_coefficients(&sc.plane_totals, &plane_weights());
    Ok(fits)
}

dispatched! {
/// The frame's moment rows: each free grain's unit moments (velocities
/// shifted by `shift`) times its bin weights, added to the rows of its
/// interval, from the keys, the sorted chunks and the plane coefficients of
/// [`pre_pass`]. The grains of one interval share a window of consecutive
/// rows, wide enough for their chunk's largest grain; they are taken in
/// tiles of [`TILE`], whose units and weights are formed and then added by
/// [`accumulate`] with the accumulators in registers. `band`: on entry the
/// slots the last pass may have written (cleared here, every other row being
/// zero); on return a superset of the slots this pass wrote.
pub(crate) fn moment_pass / moment_pass_isa(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    shift: &[[f64; 3]],
    scratch: &mut Scratch,
    moments: &mut [f64],
    band: &mut Band,
    wide: bool,
) -> () {
    if grid.dim == 3 {
        moment_pass_in::<3>(grid, frame, terms, shift, scratch, moments, band, wide)
    } else {
        moment_pass_in::<2>(grid, frame, terms, shift, scratch, moments, band, wide)
    }
}
}

/// [`moment_pass`] in dimension `DIM` (the grid's), fixed at compile time.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn moment_pass_in<const DIM: u32>(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    shift: &[[f64; 3]],
    sc: &mut Scratch,
    moments: &mut [f64],
    band: &mut Band,
    wide: bool,
) {
    let h = band.h;
    let slots = band.slots();
    let intervals = grid.n_bins - 1;
    // Clear what the last pass wrote; then `band` grows to this pass's
    // windows (a superset of the rows it writes).
    band.clear(moments, intervals);
    for (c, chunk) in frame.grains.chunks(CHUNK).enumerate() {
        let base = c * CHUNK;
        let start = &sc.start[c * (intervals + 1)..(c + 1) * (intervals + 1)];
        let order = &sc.order[base..base + chunk.len()];
        let r_max = sc.chunk_radius[c];
        // A grain of interval j reaches the bins j − f ..= j + 1 + f,
        // f = ⌊(d̄ + r)/s⌋: 2f + 2 rows, rounded up to whole accumulator
        // blocks, so at most 2f + 4 rows from slot h − f, the last being
        // h + f + 3 ≤ 2h since r ≤ radius_bound gives f ≤ h − 3.
        let (f, window) = reach(grid, r_max);
        debug_assert!(f + 3 <= h);
        band.include(h - f..h - f + window);
        for j in 0..intervals {
            let (a, b) = (start[j] as usize, start[j + 1] as usize);
            if a == b {
                continue;
            }
            // Rows (j, q), q = b − j + h, for the bins j − f ..
            let row0 = j * slots + h - f;
            let rows = &mut moments[row0 * STRIDE..(row0 + window) * STRIDE];
            let first_bin = j as i64 - f as i64;
            // The interval's grains in tiles of at most `TILE`, so that a
            // tile's units and weights stay in the L1 cache while the
            // accumulator blocks pass over them. Both buffers only grow, and
            // every element a tile uses is overwritten below (the units'
            // padding stays 0), so they are neither cleared nor copied into.
            if sc.units.len() < TILE {
                sc.units.resize(TILE, [0.0; STRIDE]);
            }
            if sc.weights.len() < 2 * TILE * window {
                sc.weights.resize(2 * TILE * window, 0.0);
            }
            for tile in order[a..b].chunks(TILE) {
                let count = tile.len();
                for (p, &i) in tile.iter().enumerate() {
                    let g = &chunk[i as usize];
                    let k = base + i as usize;
                    let y = g.position[1];
                    let t = sc.t[k];
                    let r = Grid::interpolate_at(shift, j, t);
                    let v = [
                        g.velocity[0] - r[0],
                        g.velocity[1] - r[1],
                        g.velocity[2] - r[2],
                    ];
                    let vol = Grid::volume_in::<DIM>(g.radius);
                    let inv = 1.0 / vol;
                    unit_moments(
                        &mut sc.units[p],
                        v,
                        g.angular_velocity,
                        t,
                        g.mass / vol,
                        &terms.stress(k, inv),
                        terms.spin_moment(k).map(|x| x * inv),
                        terms.dissipation[k] / vol,
                    );
                    let (w, w_mass) =
                        sc.weights[2 * p * window..2 * (p + 1) * window].split_at_mut(window);
                    grid.window_weights_with_mass::<DIM>(
                        first_bin,
                        y,
                        g.radius,
                        &sc.plane_heights,
                        &sc.plane_coefficients,
                        w,
                        w_mass,
                    );
                }
                let (units, weights) = (&sc.units[..count], &sc.weights[..2 * count * window]);
                if wide {
                    accumulate::<16>(units, weights, window, rows);
                } else {
                    accumulate::<8>(units, weights, window, rows);
                }
            }
        }
    }
}

/// `rows[q] += Σ_g W_gq · units[g]` for the `window` rows of one
/// interval, the first [`MASS_MOMENTS`] columns with `W̃_gq` instead
/// (`weights`: per grain the `window` weights `W`, then the `window`
/// weights `W̃`): [`ACC_ROWS`] rows by `COLS` columns at a time, so that
/// the accumulators stay in registers while the interval's grains stream
/// past: `COLS` = 16 (eight AVX-512 registers; two unit loads and four
/// weight broadcasts per grain feed sixteen products, so the loop is bound
/// by arithmetic rather than by loads), or 8 (for AVX2 and the baseline,
/// whose fewer or narrower registers would not hold sixteen columns). Per
/// element the additions are in grain order, whatever `COLS`: the results
/// are the same in every build.
#[inline(always)]
pub(crate) fn accumulate<const COLS: usize>(
    units: &[[f64; STRIDE]],
    weights: &[f64],
    window: usize,
    rows: &mut [f64],
) {
    debug_assert!(window.is_multiple_of(ACC_ROWS) && rows.len() == window * STRIDE);
    debug_assert_eq!(weights.len(), 2 * window * units.len());
    // The column blocks below are written for this layout.
    const { assert!(STRIDE == 64 && MASS_MOMENTS == 14 && (COLS == 8 || COLS == 16)) };
    for (group, rows) in rows.chunks_exact_mut(ACC_ROWS * STRIDE).enumerate() {
        let block = |col| Block {
            units,
            weights,
            window,
            q0: group * ACC_ROWS,
            col,
        };
        if COLS == 16 {
            block(0).add::<14, 16>(rows);
            for col in (16..STRIDE).step_by(16) {
                block(col).add::<0, 16>(rows);
            }
        } else {
            block(0).add::<8, 8>(rows);
            block(8).add::<6, 8>(rows);
            for col in (16..STRIDE).step_by(8) {
                block(col).add::<0, 8>(rows);
            }
        }
    }
}

/// One block of [`ACC_ROWS`] rows of [`accumulate`].
struct Block<'a> {
    units: &'a [[f64; STRIDE]],
    weights: &'a [f64],
    window: usize,
    q0: usize,
    col: usize,
}

impl Block<'_> {
    /// Adds the block of `COLS` columns, its first `MASS` columns with the
    /// per-mass weights (a choice fixed at compile time, so each lane's
    /// weight is a plain load).
    #[inline(always)]
    fn add<const MASS: usize, const COLS: usize>(&self, rows: &mut [f64]) {
        let (q0, col) = (self.q0, self.col);
        let mut acc = [[0.0; COLS]; ACC_ROWS];
        for (r, a) in acc.iter_mut().enumerate() {
            a.copy_from_slice(&rows[r * STRIDE + col..r * STRIDE + col + COLS]);
        }
        let window = self.window;
        for (u, ww) in self.units.iter().zip(self.weights.chunks_exact(2 * window)) {
            let u = &u[col..col + COLS];
            let w = &ww[q0..q0 + ACC_ROWS];
            let wm = &ww[window + q0..window + q0 + ACC_ROWS];
            for (r, a) in acc.iter_mut().enumerate() {
                for (x, (ax, &uk)) in a.iter_mut().zip(u).enumerate() {
                    let wq = if x < MASS { wm[r] } else { w[r] };
                    *ax += wq * uk;
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            rows[r * STRIDE + col..r * STRIDE + col + COLS].copy_from_slice(a);
        }
    }
}
