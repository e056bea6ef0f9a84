//! The straightforward two-pass reference of the one-pass ensemble
//! ([`grainflow_analyzer::stats::ensemble::Ensemble`]): direct sums by the
//! definitions of analyzer/README.md, Coarse-graining (every bin's 11 planes, the slice sizes), with
//! compensated sums, through the public API of the coarse-graining only.

use grainflow_analyzer::cg::streamlines::{plane_weights, PLANES_PER_BIN};
use grainflow_analyzer::cg::{GrainTerms, Grid, Primary};
use grainflow_analyzer::source::Frame;
use grainflow_analyzer::stats::ensemble::{fill_empty_nodes, Fluctuation};
use grainflow_analyzer::stats::Neumaier;
use grainflow_schemas::records::kind;

/// Plain per-bin sums: `ΣW σ_g` (9) and `ΣW χ_g/V_g`.
const PLAIN: usize = 10;
/// Contracted values per bin: T numerator, K (9), q_kin, q_con, q_spin.
const FRAME_VALUES: usize = 13;

/// A grain's spin moment `(1/V_g) Σ_c (ℓ_c × F_c) ℓ_c,y` straight from the
/// frame's contact records (the reference's own loop, independent of
/// [`GrainTerms`]): the force on the record's grain `i` is `force` at
/// `branch_i`, on `j` it is `−force` at `branch_j`; contacts with grains
/// not free give nothing to those.
fn direct_spin_moments(frame: &Frame<'_>, grid: &Grid) -> Vec<[f64; 3]> {
    let slot: std::collections::HashMap<u32, usize> = frame
        .grains
        .iter()
        .enumerate()
        .filter(|(_, g)| g.kind == kind::FREE)
        .map(|(k, g)| (g.id, k))
        .collect();
    let mut tau = vec![[0.0; 3]; frame.grains.len()];
    let ids: std::collections::HashSet<u32> = frame.grains.iter().map(|g| g.id).collect();
    let known = |id: u32| ids.contains(&id);
    for c in frame.contacts {
        if !(known(c.i) && known(c.j)) {
            continue;
        }
        for (id, sign, l) in [(c.i, 1.0, c.branch_i), (c.j, -1.0, c.branch_j)] {
            let Some(&k) = slot.get(&id) else { continue };
            let f = c.force.map(|x| sign * x);
            let cross = [
                l[1] * f[2] - l[2] * f[1],
                l[2] * f[0] - l[0] * f[2],
                l[0] * f[1] - l[1] * f[0],
            ];
            for a in 0..3 {
                tau[k][a] += cross[a] * l[1];
            }
        }
    }
    for (t, g) in tau.iter_mut().zip(frame.grains) {
        if g.radius > 0.0 {
            let v = grid.volume(g.radius);
            *t = t.map(|x| x / v);
        }
    }
    tau
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Every bin's weight by the direct 11-plane sum (the reference's own
/// route, independent of [`Grid::window_weights_with_mass`]).
fn direct_weights(grid: &Grid, y: f64, r: f64, out: &mut Vec<(u32, f64)>) {
    out.clear();
    for b in 0..grid.n_bins {
        let w = grid.bin_weight_direct(b, y, r);
        if w > 0.0 {
            out.push((b as u32, w));
        }
    }
}

/// The frame's plane totals `D_bk = Σ_g S_g(y_b + (k − 5) h)` over its free
/// grains, by direct sums of the slice sizes (the reference's own route).
fn direct_plane_totals(grid: &Grid, frame: &Frame<'_>) -> Vec<[f64; PLANES_PER_BIN]> {
    let mut totals = vec![[0.0; PLANES_PER_BIN]; grid.n_bins];
    for g in frame
        .grains
        .iter()
        .filter(|g| g.kind == kind::FREE && g.radius > 0.0)
    {
        for (b, t) in totals.iter_mut().enumerate() {
            for (k, tk) in t.iter_mut().enumerate() {
                let ys = grid.plane_y(b as i64, k);
                *tk += grid.slice_size(g.radius, ys - g.position[1]);
            }
        }
    }
    totals
}

/// A grain's per-mass bin weights by the definition: `Σ_k w_k S_g/D_bk`
/// over the planes with `D_bk > 0`, divided by the sum of their `w_k`
/// (bins with a non-zero weight only).
fn direct_mass_weights(
    grid: &Grid,
    totals: &[[f64; PLANES_PER_BIN]],
    y: f64,
    r: f64,
    out: &mut Vec<(u32, f64)>,
) {
    out.clear();
    let w = plane_weights();
    for (b, t) in totals.iter().enumerate() {
        let (mut sum, mut filled) = (0.0, 0.0);
        for k in 0..PLANES_PER_BIN {
            if t[k] > 0.0 {
                let ys = grid.plane_y(b as i64, k);
                sum += w[k] * grid.slice_size(r, ys - y) / t[k];
                filled += w[k];
            }
        }
        if sum > 0.0 {
            out.push((b as u32, sum / filled));
        }
    }
}

/// Node profiles of the mean velocity and the mean spin.
type Profiles = (Vec<[f64; 3]>, Vec<[f64; 3]>);

/// The straightforward two-pass reference: pass 1 sums the mean
/// profile over all frames, pass 2 (the caller replays the same frames)
/// evaluates each grain's fluctuation about it and sums the fluctuation
/// statistics directly, with compensated sums. In frame mode pass 1 is not
/// needed and pass 2 uses each frame's own profile.
#[derive(Clone, Debug)]
pub struct TwoPass {
    grid: Grid,
    mode: Fluctuation,
    terms: GrainTerms,
    weights: Vec<(u32, f64)>,
    mass_weights: Vec<(u32, f64)>,
    mean_w: Vec<Neumaier>,
    /// Per-mass sums of `u` (0..3) and `ω` (3..6).
    mean_wu: Vec<[Neumaier; 6]>,
    /// The mean velocity and spin profiles.
    mean: Option<Profiles>,
    w: Vec<Neumaier>,
    wm: Vec<Neumaier>,
    rho: Vec<Neumaier>,
    plain: Vec<[Neumaier; PLAIN]>,
    values: Vec<[Neumaier; FRAME_VALUES]>,
    frames: u64,
}

impl TwoPass {
    /// An empty reference on `grid` with fluctuation definition `mode`.
    pub fn new(grid: Grid, mode: Fluctuation) -> Self {
        let n = grid.n_bins;
        Self {
            mode,
            terms: GrainTerms::new(),
            weights: Vec::new(),
            mass_weights: Vec::new(),
            mean_w: vec![Neumaier::default(); n],
            mean_wu: vec![[Neumaier::default(); 6]; n],
            mean: None,
            w: vec![Neumaier::default(); n],
            wm: vec![Neumaier::default(); n],
            rho: vec![Neumaier::default(); n],
            plain: vec![[Neumaier::default(); PLAIN]; n],
            values: vec![[Neumaier::default(); FRAME_VALUES]; n],
            frames: 0,
            grid,
        }
    }

    /// Per-mass profile sums of one frame into `w`, `wu` (velocity, spin).
    fn profile_sums(&mut self, frame: &Frame<'_>, w: &mut [Neumaier], wu: &mut [[Neumaier; 6]]) {
        let totals = direct_plane_totals(&self.grid, frame);
        for g in frame
            .grains
            .iter()
            .filter(|g| g.kind == kind::FREE && g.radius > 0.0)
        {
            direct_mass_weights(
                &self.grid,
                &totals,
                g.position[1],
                g.radius,
                &mut self.weights,
            );
            for &(b, x) in &self.weights {
                w[b as usize].add(x);
                for i in 0..3 {
                    wu[b as usize][i].add(x * g.velocity[i]);
                    wu[b as usize][3 + i].add(x * g.angular_velocity[i]);
                }
            }
        }
    }

    /// The velocity and spin profiles on the nodes, empty nodes filled.
    fn nodes(w: &[Neumaier], wu: &[[Neumaier; 6]]) -> Option<Profiles> {
        let weight: Vec<f64> = w.iter().map(Neumaier::value).collect();
        let part = |at: usize| -> Option<Vec<[f64; 3]>> {
            let mut nodes: Vec<[f64; 3]> = (0..w.len())
                .map(|b| {
                    if weight[b] > 0.0 {
                        std::array::from_fn(|i| wu[b][at + i].value() / weight[b])
                    } else {
                        [0.0; 3]
                    }
                })
                .collect();
            fill_empty_nodes(&mut nodes, &weight).then_some(nodes)
        };
        Some((part(0)?, part(3)?))
    }

    /// Pass 1: the mean profile.
    pub fn pass1(&mut self, frame: &Frame<'_>) {
        let mut w = std::mem::take(&mut self.mean_w);
        let mut wu = std::mem::take(&mut self.mean_wu);
        self.profile_sums(frame, &mut w, &mut wu);
        self.mean_w = w;
        self.mean_wu = wu;
    }

    /// Pass 2: the fluctuation statistics (replay the frames of pass 1).
    pub fn pass2(&mut self, frame: &Frame<'_>) {
        let n = self.grid.n_bins;
        let profile = match self.mode {
            Fluctuation::Ensemble => {
                if self.mean.is_none() {
                    self.mean = Self::nodes(&self.mean_w, &self.mean_wu);
                }
                self.mean.clone()
            }
            Fluctuation::Frame => {
                let mut w = vec![Neumaier::default(); n];
                let mut wu = vec![[Neumaier::default(); 6]; n];
                self.profile_sums(frame, &mut w, &mut wu);
                Self::nodes(&w, &wu)
            }
        };
        self.terms.compute(frame);
        let tau = direct_spin_moments(frame, &self.grid);
        self.frames += 1;
        let totals = direct_plane_totals(&self.grid, frame);
        for (k, g) in frame.grains.iter().enumerate() {
            if g.kind != kind::FREE || g.radius <= 0.0 {
                continue;
            }
            direct_weights(&self.grid, g.position[1], g.radius, &mut self.weights);
            direct_mass_weights(
                &self.grid,
                &totals,
                g.position[1],
                g.radius,
                &mut self.mass_weights,
            );
            let vol = self.grid.volume(g.radius);
            let rho = g.mass / vol;
            let sigma = self.terms.stress(k, 1.0 / vol);
            let up = profile.as_ref().map(|(p, _)| {
                let m = self.grid.interpolate(p, g.position[1]);
                sub(g.velocity, m)
            });
            let wp = profile.as_ref().map(|(_, p)| {
                let m = self.grid.interpolate(p, g.position[1]);
                sub(g.angular_velocity, m)
            });
            for &(b, x) in &self.mass_weights {
                let b = b as usize;
                self.wm[b].add(x);
                self.rho[b].add(x * rho);
                if let Some(u) = up {
                    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
                    self.values[b][0].add(0.5 * x * uu);
                }
            }
            for &(b, x) in &self.weights {
                let b = b as usize;
                self.w[b].add(x);
                for i in 0..9 {
                    self.plain[b][i].add(x * sigma[i]);
                }
                self.plain[b][9].add(x * self.terms.dissipation[k] / vol);
                if let Some(u) = up {
                    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
                    let v = &mut self.values[b];
                    for i in 0..3 {
                        for j in 0..3 {
                            v[1 + 3 * i + j].add(x * rho * u[i] * u[j]);
                        }
                    }
                    v[10].add(0.5 * x * rho * uu * u[1]);
                    for i in 0..3 {
                        v[11].add(-x * sigma[3 * i + 1] * u[i]);
                    }
                }
                if let Some(w) = wp {
                    for a in 0..3 {
                        self.values[b][12].add(-x * tau[k][a] * w[a]);
                    }
                }
            }
        }
    }

    /// The averaged primary fields after pass 2.
    pub fn primary(&self) -> Vec<Primary> {
        let nf = self.frames.max(1) as f64;
        let area = self.grid.plane_size;
        // The reported mean profile is the pass-1 mean in both modes.
        let mean = Self::nodes(&self.mean_w, &self.mean_wu);
        (0..self.grid.n_bins)
            .map(|b| {
                let w = self.w[b].value();
                let wm = self.wm[b].value();
                let v = &self.values[b];
                let p = &self.plain[b];
                let mut kinetic = [0.0; 9];
                let mut contact = [0.0; 9];
                for i in 0..9 {
                    kinetic[i] = -v[1 + i].value() / (nf * area);
                    contact[i] = p[i].value() / (nf * area);
                }
                Primary {
                    y: self.grid.bin_centre(b),
                    packing_fraction: w / (nf * area),
                    grain_density: (wm > 0.0).then(|| self.rho[b].value() / wm),
                    velocity: (wm > 0.0).then(|| mean.as_ref().map(|m| m.0[b]).unwrap_or([0.0; 3])),
                    spin: (wm > 0.0).then(|| mean.as_ref().map(|m| m.1[b]).unwrap_or([0.0; 3])),
                    granular_temperature: (wm > 0.0).then(|| v[0].value() / wm),
                    contact_stress: contact,
                    kinetic_stress: kinetic,
                    flux_contact: v[11].value() / (nf * area),
                    flux_kinetic: v[10].value() / (nf * area),
                    flux_spin: v[12].value() / (nf * area),
                    dissipation: p[9].value() / (nf * area),
                }
            })
            .collect()
    }
}
