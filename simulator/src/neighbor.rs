//! O(N) neighbour search: cell lists feeding Verlet half lists with a skin.
//!
//! A pair `(i, j)`, `i < j` (storage indices), enters the list of `i` when its
//! centre distance is below `r_i + r_j + skin`. Pairs of two plate grains are
//! never listed (plates are rigid). Each entry stores the periodic image as a
//! code into a shift table, so that between rebuilds the separation is
//! `x_i − x_j + shift` without any rounding. Lists are sorted by `j`, which
//! lets the tangential history move from an old list to a new one by a merge.
//! The minimum image is unique because every periodic length is at least
//! twice the cut-off ([`crate::setup::SetupError::BoxTooSmall`]).

use crate::math::{Dim, Vect};
use crate::setup::Kind;

/// One neighbour entry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Neighbor {
    /// The other grain (storage index, `> i`).
    pub j: u32,
    /// Image code into the shift table.
    pub image: u8,
}

/// Number of image codes (`3^DIM`, padded to the 3D count).
pub const IMAGE_CODES: usize = 27;

/// Image code of the integer shifts `s_k ∈ {−1, 0, 1}` (`x_i − x_j − s·L`).
pub fn image_code(s: [i32; 3]) -> u8 {
    ((s[0] + 1) + 3 * (s[1] + 1) + 9 * (s[2] + 1)) as u8
}

/// Minimum-image separation of `dx` and its image code. Positions are
/// wrapped into `[0, L)` before a build, so `|dx| < L` and one comparison per
/// side replaces a rounding (a libm call on baseline x86-64).
#[inline]
fn minimum_image<D: Dim>(mut dx: D::Vector, l: D::Vector, periodic: [bool; 3]) -> (D::Vector, u8) {
    let mut s = [0i32; 3];
    for k in 0..D::DIM {
        if periodic[k] {
            let lk = l.get(k);
            let x = dx.get(k);
            if x > 0.5 * lk {
                s[k] = 1;
                dx.set(k, x - lk);
            } else if x < -0.5 * lk {
                s[k] = -1;
                dx.set(k, x + lk);
            }
        }
    }
    (dx, image_code(s))
}

/// The shift vector of every image code for box lengths `l`.
pub fn shift_table<D: Dim>(l: D::Vector) -> [D::Vector; IMAGE_CODES] {
    let mut t = [D::Vector::default(); IMAGE_CODES];
    for (code, slot) in t.iter_mut().enumerate() {
        let s = [
            (code % 3) as i32 - 1,
            ((code / 3) % 3) as i32 - 1,
            (code / 9) as i32 - 1,
        ];
        for k in 0..D::DIM {
            slot.set(k, -(s[k] as f64) * l.get(k));
        }
    }
    t
}

/// Half neighbour list in compressed rows, with its reverse index.
#[derive(Clone, Debug, Default)]
pub struct NeighborList {
    /// Row starts (`n + 1` entries).
    pub start: Vec<u32>,
    /// Entries, row by row, sorted by `j` within a row.
    pub entries: Vec<Neighbor>,
    /// Reverse row starts (`n + 1`): pairs in which a grain is the `j`.
    pub rev_start: Vec<u32>,
    /// Pair indices of the reverse rows, increasing.
    pub rev_pair: Vec<u32>,
    cell_start: Vec<u32>,
    cell_grains: Vec<u32>,
    grain_cell: Vec<u32>,
}

/// Geometry a build needs.
pub struct BuildGeometry<'a, D: Dim> {
    /// Wrapped positions.
    pub pos: &'a [D::Vector],
    /// Radii.
    pub radius: &'a [f64],
    /// Kinds.
    pub kind: &'a [Kind],
    /// Box lengths.
    pub box_lengths: D::Vector,
    /// Periodic axes.
    pub periodic: [bool; 3],
    /// Skin (absolute).
    pub skin: f64,
    /// Pairs `(i, j)`, `i < j`, sorted, listed whatever their distance
    /// (contacts of the last step).
    pub keep: &'a [(u32, u32)],
    /// Build the rows with rayon (in the caller's pool); the list is the same.
    pub parallel: bool,
    /// The most pairs the list may hold (the memory a run may use): a
    /// build that would list more stops and fails instead of allocating.
    pub max_pairs: usize,
}

/// A neighbour-list build that would exceed its pair budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TooManyPairs {
    /// The pairs listed when the build stopped (at least).
    pub pairs: usize,
}

/// Grains per parallel build chunk.
const BUILD_CHUNK: usize = 1024;

impl NeighborList {
    /// Rebuilds the list in place (buffers are reused).
    ///
    /// # Errors
    /// The list would hold more than [`BuildGeometry::max_pairs`] pairs (or
    /// its memory cannot be had): nothing is allocated for the rest, the
    /// list is left empty.
    pub fn build<D: Dim>(&mut self, g: &BuildGeometry<'_, D>) -> Result<(), TooManyPairs> {
        let n = g.pos.len();
        let rmax = g.radius.iter().copied().fold(0.0, f64::max);
        let cutoff = 2.0 * rmax + g.skin;
        // Cell grid.
        let mut lo = [0.0f64; 3];
        let mut cs = [1.0f64; 3];
        let mut nc = [1usize; 3];
        for k in 0..D::DIM {
            if g.periodic[k] {
                let l = g.box_lengths.get(k);
                nc[k] = ((l / cutoff).floor() as usize).max(1);
                cs[k] = l / nc[k] as f64;
            } else {
                let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
                for p in g.pos {
                    a = a.min(p.get(k));
                    b = b.max(p.get(k));
                }
                if n == 0 {
                    a = 0.0;
                    b = 0.0;
                }
                lo[k] = a;
                cs[k] = cutoff;
                nc[k] = (((b - a) / cutoff).floor() as usize + 1).max(1);
            }
        }
        // At most max(8 n, 4096) cells (LAMMPS too grows its bins in a box
        // mostly empty): a huge box would otherwise ask for more cells than
        // memory holds (a 10¹² box: 10³⁶). Cells only grow, so every pair
        // within the cut-off still meets in neighbouring cells.
        let budget = (8 * n).max(4096) as f64;
        while nc.iter().map(|&c| c as f64).product::<f64>() > budget {
            for k in 0..D::DIM {
                if nc[k] == 1 {
                    continue;
                }
                if g.periodic[k] {
                    nc[k] /= 2;
                    cs[k] = g.box_lengths.get(k) / nc[k] as f64;
                } else {
                    let span = (nc[k] - 1) as f64 * cs[k];
                    cs[k] *= 2.0;
                    nc[k] = ((span / cs[k]).floor() as usize + 1).max(1);
                }
            }
        }
        let ncells = nc[0] * nc[1] * nc[2];
        let cell_of = |p: D::Vector| -> usize {
            let mut c = [0usize; 3];
            for k in 0..D::DIM {
                let f = ((p.get(k) - lo[k]) / cs[k]).floor();
                c[k] = (f.max(0.0) as usize).min(nc[k] - 1);
            }
            c[0] + nc[0] * (c[1] + nc[1] * c[2])
        };
        // Counting sort of grains into cells.
        self.cell_start.clear();
        self.cell_start.resize(ncells + 1, 0);
        self.grain_cell.clear();
        for p in g.pos {
            let c = cell_of(*p);
            self.grain_cell.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..ncells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.cell_grains.clear();
        self.cell_grains.resize(n, 0);
        let mut fill: Vec<u32> = self.cell_start[..ncells].to_vec();
        for i in 0..n {
            let c = self.grain_cell[i] as usize;
            self.cell_grains[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        // Neighbour cells per axis (deduplicated for short periodic axes).
        let offsets = |k: usize, c: usize| -> ([usize; 3], usize) {
            let mut out = [0usize; 3];
            let mut m = 0;
            if k >= D::DIM {
                return ([0, 0, 0], 1);
            }
            for d in [-1i64, 0, 1] {
                let v = c as i64 + d;
                let w = if g.periodic[k] {
                    v.rem_euclid(nc[k] as i64) as usize
                } else if v < 0 || v >= nc[k] as i64 {
                    continue;
                } else {
                    v as usize
                };
                if !out[..m].contains(&w) {
                    out[m] = w;
                    m += 1;
                }
            }
            (out, m)
        };
        let l = g.box_lengths;
        let (cell_start, cell_grains, grain_cell) =
            (&self.cell_start, &self.cell_grains, &self.grain_cell);
        // Rows of grains lo..hi into `out` (sorted by j), their lengths into `lens`.
        let rows = |lo: usize, hi: usize, out: &mut Vec<Neighbor>, lens: &mut Vec<u32>| {
            let mut kp = g.keep.partition_point(|p| (p.0 as usize) < lo);
            for i in lo..hi {
                let xi = g.pos[i];
                let ri = g.radius[i];
                let plate_i = g.kind[i] != Kind::Free;
                let c = grain_cell[i] as usize;
                let cc = [c % nc[0], (c / nc[0]) % nc[1], c / (nc[0] * nc[1])];
                let row = out.len();
                let (ox, mx) = offsets(0, cc[0]);
                let (oy, my) = offsets(1, cc[1]);
                let (oz, mz) = offsets(2, cc[2]);
                for &cz in &oz[..mz] {
                    for &cy in &oy[..my] {
                        for &cx in &ox[..mx] {
                            let cell = cx + nc[0] * (cy + nc[1] * cz);
                            let (a, b) = (cell_start[cell] as usize, cell_start[cell + 1] as usize);
                            for &j in &cell_grains[a..b] {
                                let j = j as usize;
                                if j <= i || (plate_i && g.kind[j] != Kind::Free) {
                                    continue;
                                }
                                let (dx, image) = minimum_image::<D>(xi - g.pos[j], l, g.periodic);
                                let rc = ri + g.radius[j] + g.skin;
                                if dx.norm2() < rc * rc {
                                    out.push(Neighbor { j: j as u32, image });
                                }
                            }
                        }
                    }
                }
                // Contacts of the last step stay listed (minimum image).
                while kp < g.keep.len() && g.keep[kp].0 as usize == i {
                    let j = g.keep[kp].1 as usize;
                    kp += 1;
                    if out[row..].iter().any(|e| e.j as usize == j) {
                        continue;
                    }
                    let (_, image) = minimum_image::<D>(xi - g.pos[j], l, g.periodic);
                    out.push(Neighbor { j: j as u32, image });
                }
                out[row..].sort_unstable_by_key(|e| e.j);
                lens.push((out.len() - row) as u32);
                if out.len() > g.max_pairs {
                    return false;
                }
            }
            true
        };
        self.entries.clear();
        let mut lens: Vec<u32> = Vec::with_capacity(n);
        if g.parallel && n > 4 * BUILD_CHUNK {
            // Rows are independent: build fixed chunks in parallel, concatenate in order.
            use rayon::prelude::*;
            let parts: Vec<(Vec<Neighbor>, Vec<u32>, bool)> = (0..n.div_ceil(BUILD_CHUNK))
                .into_par_iter()
                .map(|c| {
                    let (lo, hi) = (c * BUILD_CHUNK, ((c + 1) * BUILD_CHUNK).min(n));
                    let (mut out, mut ls) = (Vec::new(), Vec::with_capacity(hi - lo));
                    let fits = rows(lo, hi, &mut out, &mut ls);
                    (out, ls, fits)
                })
                .collect();
            let total: usize = parts.iter().map(|p| p.0.len()).sum();
            if total > g.max_pairs
                || parts.iter().any(|p| !p.2)
                || self.entries.try_reserve(total).is_err()
            {
                self.empty(n);
                return Err(TooManyPairs { pairs: total });
            }
            for (out, ls, _) in parts {
                self.entries.extend_from_slice(&out);
                lens.extend_from_slice(&ls);
            }
        } else {
            let mut out = std::mem::take(&mut self.entries);
            let fits = rows(0, n, &mut out, &mut lens);
            let pairs = out.len();
            self.entries = out;
            if !fits {
                self.empty(n);
                return Err(TooManyPairs { pairs });
            }
        }
        self.start.clear();
        self.start.push(0);
        let mut acc = 0u32;
        for len in lens {
            acc += len;
            self.start.push(acc);
        }
        self.index_reverse(n, &mut fill);
        Ok(())
    }

    /// A valid list of `n` empty rows (what a failed build leaves).
    fn empty(&mut self, n: usize) {
        self.entries.clear();
        self.entries.shrink_to_fit();
        self.start.clear();
        self.start.resize(n + 1, 0);
        self.rev_start.clear();
        self.rev_start.resize(n + 1, 0);
        self.rev_pair.clear();
    }

    /// The reverse index (`rev_start`, `rev_pair`) of the rows; `fill` is
    /// scratch.
    fn index_reverse(&mut self, n: usize, fill: &mut Vec<u32>) {
        self.rev_start.clear();
        self.rev_start.resize(n + 1, 0);
        for e in &self.entries {
            self.rev_start[e.j as usize + 1] += 1;
        }
        for i in 0..n {
            self.rev_start[i + 1] += self.rev_start[i];
        }
        self.rev_pair.clear();
        self.rev_pair.resize(self.entries.len(), 0);
        fill.clear();
        fill.extend_from_slice(&self.rev_start[..n]);
        for k in 0..self.entries.len() {
            let j = self.entries[k].j as usize;
            self.rev_pair[fill[j] as usize] = k as u32;
            fill[j] += 1;
        }
    }

    /// A list of `n` grains from its rows as [`NeighborList::build`] left
    /// them (a checkpoint's): row starts and entries, checked (`n + 1`
    /// increasing starts ending at the entry count, `i < j < n` and rows
    /// sorted by `j`, image codes below [`IMAGE_CODES`]).
    ///
    /// # Errors
    /// What is wrong, in words.
    pub fn from_rows(n: usize, start: Vec<u32>, entries: Vec<Neighbor>) -> Result<Self, String> {
        if start.len() != n + 1 || start[0] != 0 || start[n] as usize != entries.len() {
            return Err(format!(
                "neighbour list: {} row starts ending at {:?} for {n} grains and {} entries",
                start.len(),
                start.last(),
                entries.len()
            ));
        }
        for i in 0..n {
            let (a, b) = (start[i] as usize, start[i + 1] as usize);
            if a > b {
                return Err(format!("neighbour list: row {i} starts after its end"));
            }
            if b > entries.len() {
                return Err(format!("neighbour list: row {i} ends past the entries"));
            }
            let mut last = i as u32;
            for e in &entries[a..b] {
                if e.j <= last || e.j as usize >= n || e.image as usize >= IMAGE_CODES {
                    return Err(format!(
                        "neighbour list: row {i} has entry j = {} (image {}) out of order or range",
                        e.j, e.image
                    ));
                }
                last = e.j;
            }
        }
        let mut nl = NeighborList {
            start,
            entries,
            ..NeighborList::default()
        };
        nl.index_reverse(n, &mut Vec::new());
        Ok(nl)
    }

    /// Number of listed pairs.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when no pair is listed.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{D3, V3};

    /// `n` pseudo-random grains (radii 0.4–0.6) in a box of lengths `l`.
    fn random_grains(seed: u64, n: usize, l: V3) -> (Vec<V3>, Vec<f64>) {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let pos = (0..n)
            .map(|_| V3::new(l.x * rnd(), l.y * rnd(), l.z * rnd()))
            .collect();
        let radius = (0..n).map(|_| 0.4 + 0.2 * rnd()).collect();
        (pos, radius)
    }

    #[test]
    fn finds_the_same_pairs_as_brute_force_across_periodic_boundaries() {
        // Pseudo-random grains in a periodic 6 x 5 x 6 box.
        let l = V3::new(6.0, 5.0, 6.0);
        let n = 150;
        let (pos, radius) = random_grains(12345, n, l);
        let kind = vec![Kind::Free; n];
        let geometry = |max_pairs| BuildGeometry::<D3> {
            pos: &pos,
            radius: &radius,
            kind: &kind,
            box_lengths: l,
            periodic: [true, false, true],
            skin: 0.2,
            keep: &[],
            parallel: false,
            max_pairs,
        };
        let mut nl = NeighborList::default();
        nl.build(&geometry(usize::MAX)).unwrap();
        let mut brute = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let mut d = pos[i] - pos[j];
                d.x -= 6.0 * (d.x / 6.0).round();
                d.z -= 6.0 * (d.z / 6.0).round();
                let rc = radius[i] + radius[j] + 0.2;
                if d.norm2() < rc * rc {
                    brute.push((i as u32, j as u32));
                }
            }
        }
        let mut listed = Vec::new();
        for i in 0..n {
            for e in &nl.entries[nl.start[i] as usize..nl.start[i + 1] as usize] {
                listed.push((i as u32, e.j));
            }
        }
        assert_eq!(listed, brute);
        // Reverse index covers every pair once.
        assert_eq!(nl.rev_pair.len(), listed.len());
        // A budget of exactly the pairs passes; one fewer fails and leaves
        // a valid empty list.
        let pairs = nl.len();
        nl.build(&geometry(pairs)).unwrap();
        assert_eq!(nl.len(), pairs);
        let e = nl.build(&geometry(pairs - 1)).unwrap_err();
        assert!(e.pairs >= pairs - 1 && e.pairs <= pairs, "{e:?}");
        assert_eq!(nl.len(), 0);
        assert_eq!(nl.start, vec![0; n + 1]);
        assert_eq!(nl.rev_start, vec![0; n + 1]);
    }

    #[test]
    fn parallel_build_gives_the_same_list() {
        let l = V3::new(30.0, 12.0, 30.0);
        let n = 6000;
        let (pos, radius) = random_grains(99, n, l);
        let kind = vec![Kind::Free; n];
        let keep = [(3u32, 5000u32), (10, 11)];
        let build = |parallel| {
            let mut nl = NeighborList::default();
            let g = BuildGeometry::<D3> {
                pos: &pos,
                radius: &radius,
                kind: &kind,
                box_lengths: l,
                periodic: [true, false, true],
                skin: 0.2,
                keep: &keep,
                parallel,
                max_pairs: usize::MAX,
            };
            rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()
                .unwrap()
                .install(|| nl.build::<D3>(&g))
                .unwrap();
            nl
        };
        let (a, b) = (build(false), build(true));
        assert_eq!(a.start, b.start);
        assert_eq!(a.entries, b.entries);
        assert_eq!(a.rev_pair, b.rev_pair);
        // The kept far pair is listed.
        assert!(a.entries[a.start[3] as usize..a.start[4] as usize]
            .iter()
            .any(|e| e.j == 5000));
        // Rebuilt from its rows (a checkpoint's), the list is the same,
        // reverse index included; damaged rows are refused.
        let c = NeighborList::from_rows(n, a.start.clone(), a.entries.clone()).unwrap();
        assert_eq!((&c.start, &c.entries), (&a.start, &a.entries));
        assert_eq!((&c.rev_start, &c.rev_pair), (&a.rev_start, &a.rev_pair));
        let mut bad = a.entries.clone();
        let k = a.start[3] as usize;
        bad[k].j = 3;
        assert!(NeighborList::from_rows(n, a.start.clone(), bad).is_err());
        let mut bad = a.entries.clone();
        bad[k].image = 27;
        assert!(NeighborList::from_rows(n, a.start.clone(), bad).is_err());
        assert!(NeighborList::from_rows(n + 1, a.start.clone(), a.entries.clone()).is_err());
        let mut short = a.start.clone();
        short[n] -= 1;
        assert!(NeighborList::from_rows(n, short, a.entries.clone()).is_err());
    }
}
