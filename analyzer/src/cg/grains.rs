//! Per-grain contact terms from a frame's contact records (analyzer/README.md, Coarse-graining).
//!
//! * Contact stress `σ_g^con = (1/V_g) Σ_c F_c ⊗ ℓ_c`, row-major
//!   `σ_ij = (1/V_g) Σ_c F_i ℓ_j` (`i` the force component, `j` the branch
//!   component, so that `t_i = σ_ij n_j`). [`GrainTerms`] holds the force
//!   moment `Σ_c F_c ⊗ ℓ_c`; the grain passes, which compute `1/V_g`
//!   anyway, apply the volume ([`GrainTerms::stress`]). A record's `force`
//!   is the force on grain `i` with branch `branch_i`; grain `j` gets
//!   `−force` with `branch_j`. Tensile positive: a compressive contact pushes `i` away from
//!   `j` while `ℓ_i` points towards `j`, so `F·ℓ < 0`.
//! * Spin moment `τ_g = (1/V_g) Σ_c (ℓ_c × F_c) ℓ_c,y` (the `y` column of
//!   the contact torques' moment): the contact-point part of the energy
//!   flux, `[−τ_g · ω'_g]`, is the work of the contact forces at the spin
//!   part `ω'_g × ℓ_c` of the contact points' velocity fluctuation
//!   (`F·(ω' × ℓ) = ω'·(ℓ × F)`). [`GrainTerms::spin_moment`] holds it times `V_g`.
//! * Dissipation `χ_g = ½ Σ_c χ_c` over the grain's contacts with other free
//!   grains, plus all of `χ_c` of its contacts with plate grains.
//! * Plate grains (kind ≠ free) get nothing: they are excluded from the
//!   fields, but their contacts count in the free grains' terms.
//!   Contacts naming an unknown grain id are skipped and counted.

use crate::cg::isa::Isa;
use crate::source::Frame;
use grainflow_schemas::records::kind;
use grainflow_schemas::GrainRecord;

/// Per-grain force moment `Σ F⊗ℓ` (the contact stress times `V_g`) and
/// dissipation of one frame, indexed like the frame's grain records. Buffers are reused from frame to frame.
#[derive(Clone, Debug, Default)]
pub struct GrainTerms {
    /// Instruction set of the contact loop (`None`: the process default).
    pub isa: Option<Isa>,
    /// Id → slot map: the record index, with [`FREE_SLOT`] set for a free
    /// grain ([`NO_GRAIN`]: no such grain), built for the records with the
    /// ids `ids` and free flags `free`.
    index: Vec<u32>,
    ids: Vec<u32>,
    free: Vec<u8>,
    /// The force moment `Σ_c F_c ⊗ ℓ_c` (row-major, `Σ F_i ℓ_j`): the
    /// contact stress times `V_g`; each row padded to four (the fourth is
    /// never read), so that a contact adds three whole 4-lane rows
    /// `F_i (ℓ_0, ℓ_1, ℓ_2, 0)` to each of its grains.
    force_moment: Vec<[[f64; 4]; 3]>,
    /// `Σ_c (ℓ_c × F_c) ℓ_c,y` (the fourth lane never read).
    spin_moment: Vec<[f64; 4]>,
    /// `χ_g` (energy per time, not divided by the volume).
    pub dissipation: Vec<f64>,
    /// Contacts of this frame that named a grain id not in the frame.
    pub unknown_contacts: u64,
}

impl GrainTerms {
    /// Empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The instruction set of the contact loop (the process default unless
    /// chosen).
    pub fn isa(&self) -> Isa {
        self.isa.unwrap_or_else(Isa::detect_cached)
    }

    /// Empty buffers, with the contact loop built for `isa`.
    pub fn with_isa(isa: Isa) -> Self {
        Self {
            isa: Some(isa),
            ..Self::default()
        }
    }

    /// The contact stress `σ_g^con = Σ_c F_c ⊗ ℓ_c / V_g` of record `k`,
    /// given `1/V_g`.
    #[inline(always)]
    pub fn stress(&self, k: usize, inv_volume: f64) -> [f64; 9] {
        self.force_moment(k).map(|x| x * inv_volume)
    }

    /// The force moment `Σ_c F_c ⊗ ℓ_c` of record `k` (row-major): the
    /// contact stress times `V_g`.
    #[inline(always)]
    pub fn force_moment(&self, k: usize) -> [f64; 9] {
        let m = &self.force_moment[k];
        std::array::from_fn(|x| m[x / 3][x % 3])
    }

    /// The spin moment `Σ_c (ℓ_c × F_c) ℓ_c,y` of record `k` (the module
    /// documentation): `τ_g` times `V_g`.
    #[inline(always)]
    pub fn spin_moment(&self, k: usize) -> [f64; 3] {
        let m = &self.spin_moment[k];
        [m[0], m[1], m[2]]
    }

    /// Computes the terms of `frame`.
    pub fn compute(&mut self, frame: &Frame<'_>) {
        compute_isa(self.isa(), self, frame, None);
    }

    /// [`GrainTerms::compute`], given whether the id map fits the frame's
    /// records ([`GrainTerms::map_fits_all`]), checked by the caller's own
    /// pass over the records (`map_len() == n` and
    /// [`GrainTerms::map_fits`] for every record).
    pub fn compute_with_map_check(&mut self, frame: &Frame<'_>, map_fits: bool) {
        compute_isa(self.isa(), self, frame, Some(map_fits));
    }

    /// Whether the id map fits `grains`: as many records as it was built
    /// for, each with its id and kind ([`GrainTerms::map_fits`]).
    pub fn map_fits_all(&self, grains: &[GrainRecord]) -> bool {
        self.ids.len() == grains.len()
            && grains
                .iter()
                .enumerate()
                .fold(true, |same, (k, g)| same & self.map_fits(k, g))
    }

    /// How many records the id map was built for.
    pub fn map_len(&self) -> usize {
        self.ids.len()
    }

    /// Whether record `k` has the id and the kind (free or not) that the id
    /// map was built for.
    #[inline(always)]
    pub fn map_fits(&self, k: usize, g: &GrainRecord) -> bool {
        (self.ids.get(k) == Some(&g.id))
            & (self.free.get(k) == Some(&u8::from(g.kind == kind::FREE)))
    }
}

crate::cg::isa::dispatched! {
    fn compute / compute_isa(terms: &mut GrainTerms, frame: &Frame<'_>, map_fits: Option<bool>) -> () {
        terms.compute_impl(frame, map_fits);
    }
}

/// The id map's entry of an id with no grain record.
const NO_GRAIN: u32 = u32::MAX;
/// The id map's flag of a free grain (the other bits: its record index).
const FREE_SLOT: u32 = 1 << 31;

/// How many contact records ahead the contact loop prefetches.
const PREFETCH_AHEAD: usize = 8;

impl GrainTerms {
    #[inline(always)]
    fn compute_impl(&mut self, frame: &Frame<'_>, map_fits: Option<bool>) {
        let n = frame.grains.len();
        self.force_moment.clear();
        self.force_moment.resize(n, [[0.0; 4]; 3]);
        self.spin_moment.clear();
        self.spin_moment.resize(n, [0.0; 4]);
        self.dissipation.clear();
        self.dissipation.resize(n, 0.0);
        self.unknown_contacts = 0;
        // The id → slot map (record index and free flag in one word, so a
        // contact's grain costs one scattered read). It depends on the ids
        // and kinds alone, and the simulator's never change order (it orders
        // its records by position once and keeps the packing's ids), so it
        // is kept while every record has the id and the kind it had when the
        // map was built: one pass over the records checks that (the
        // caller's own pass, when it gives `map_fits`).
        assert!(
            n < NO_GRAIN as usize,
            "{n} grain records: more than the id map holds"
        );
        let same = map_fits.unwrap_or_else(|| self.map_fits_all(frame.grains));
        if !same {
            self.ids.clear();
            self.ids.extend(frame.grains.iter().map(|g| g.id));
            self.free.clear();
            self.free
                .extend(frame.grains.iter().map(|g| u8::from(g.kind == kind::FREE)));
            let max_id = self.ids.iter().copied().max().unwrap_or(0);
            self.index.clear();
            self.index.resize(max_id as usize + 1, NO_GRAIN);
            for (k, (&id, &free)) in self.ids.iter().zip(&self.free).enumerate() {
                self.index[id as usize] = k as u32 | if free != 0 { FREE_SLOT } else { 0 };
            }
        }
        let index = &self.index;
        let lookup = |id: u32| index.get(id as usize).copied().filter(|&s| s != NO_GRAIN);
        for (k, c) in frame.contacts.iter().enumerate() {
            // The records stream from memory faster than the hardware
            // prefetcher fetches them ahead: ask for both cache lines of
            // the record PREFETCH_AHEAD places on.
            if let Some(ahead) = frame.contacts.get(k + PREFETCH_AHEAD) {
                crate::cg::isa::prefetch(ahead);
            }
            let (Some(a), Some(b)) = (lookup(c.i), lookup(c.j)) else {
                self.unknown_contacts += 1;
                continue;
            };
            let (free_a, free_b) = (a & FREE_SLOT != 0, b & FREE_SLOT != 0);
            let (a, b) = ((a & !FREE_SLOT) as usize, (b & !FREE_SLOT) as usize);
            let share = if free_a && free_b { 0.5 } else { 1.0 };
            // Row i of F ⊗ ℓ is F_i ℓ: a broadcast times one 4-lane vector
            // (an 8-lane pattern of the F_i would be a gather).
            let pad = |l: [f64; 3]| [l[0], l[1], l[2], 0.0];
            let (li, lj) = (pad(c.branch_i), pad(c.branch_j));
            // (ℓ × F) ℓ_y of each side (grain j: ℓ_j × (−F)).
            let spin = |l: [f64; 3]| {
                let f = c.force;
                let y = l[1];
                [
                    (l[1] * f[2] - l[2] * f[1]) * y,
                    (l[2] * f[0] - l[0] * f[2]) * y,
                    (l[0] * f[1] - l[1] * f[0]) * y,
                    0.0,
                ]
            };
            if free_a {
                for (s, x) in self.spin_moment[a].iter_mut().zip(spin(c.branch_i)) {
                    *s += x;
                }
                for (row, &f) in self.force_moment[a].iter_mut().zip(&c.force) {
                    for (s, &l) in row.iter_mut().zip(&li) {
                        *s += f * l;
                    }
                }
                self.dissipation[a] += share * c.dissipation;
            }
            if free_b {
                for (s, x) in self.spin_moment[b].iter_mut().zip(spin(c.branch_j)) {
                    *s -= x;
                }
                for (row, &f) in self.force_moment[b].iter_mut().zip(&c.force) {
                    for (s, &l) in row.iter_mut().zip(&lj) {
                        *s -= f * l;
                    }
                }
                self.dissipation[b] += share * c.dissipation;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;
    use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord};

    fn grains(ids: &[u32]) -> Vec<GrainRecord> {
        ids.iter()
            .enumerate()
            .map(|(k, &id)| GrainRecord {
                id,
                // Every seventh record a plate grain.
                kind: if k % 7 == 3 {
                    kind::BOTTOM_PLATE
                } else {
                    kind::FREE
                },
                radius: 0.5,
                mass: 1.0,
                ..Default::default()
            })
            .collect()
    }

    fn contacts(ids: &[u32], rng: &mut Rng) -> Vec<ContactRecord> {
        let n = ids.len();
        (0..3 * n)
            .map(|k| {
                let mut v = || {
                    [
                        rng.uniform() - 0.5,
                        rng.uniform() - 0.5,
                        rng.uniform() - 0.5,
                    ]
                };
                ContactRecord {
                    i: ids[k % n],
                    j: ids[(k * 7 + 3) % n],
                    force: v(),
                    branch_i: v(),
                    branch_j: v(),
                    dissipation: rng.uniform(),
                    ..Default::default()
                }
            })
            .collect()
    }

    /// The terms of one frame by a fresh `GrainTerms` and by `reused`.
    fn both(reused: &mut GrainTerms, g: &[GrainRecord], c: &[ContactRecord]) -> GrainTerms {
        let header = FrameHeader::default();
        let frame = Frame {
            header: &header,
            grains: g,
            contacts: c,
        };
        reused.compute(&frame);
        let mut fresh = GrainTerms::new();
        fresh.compute(&frame);
        fresh
    }

    #[test]
    fn the_id_map_kept_from_frame_to_frame_follows_the_records() {
        // A GrainTerms reused over frames whose ids or kinds stay or change
        // (shuffled twice, two records swapped, one id replaced twice, other
        // records made plate grains, the identity, the shuffle again,
        // reversed) gives every frame the terms of a fresh one, with the
        // same count of contacts naming an id not in the frame; so does one
        // given the map check by its caller, as the ensemble's
        // pre-pass does (record by record).
        let mut rng = Rng::new(5);
        let n = 60;
        let shuffled: Vec<u32> = (0..n as u32).map(|k| (k * 37 + 11) % n as u32).collect();
        let mut ids = shuffled.clone();
        let mut reused = GrainTerms::new();
        let mut checked = GrainTerms::new();
        let mut frames = vec![(ids.clone(), 3), (ids.clone(), 3)];
        ids.swap(4, 40);
        frames.push((ids.clone(), 3));
        ids[9] = 1000;
        frames.push((ids.clone(), 3));
        frames.push((ids.clone(), 3));
        frames.push((ids.clone(), 5));
        frames.push(((0..n as u32).collect(), 5));
        frames.push((shuffled, 3));
        frames.push(((0..n as u32).rev().collect(), 3));
        for (f, (ids, plates)) in frames.iter().enumerate() {
            let g: Vec<GrainRecord> = grains(ids)
                .into_iter()
                .enumerate()
                .map(|(k, g)| GrainRecord {
                    kind: if k % 7 == *plates {
                        kind::BOTTOM_PLATE
                    } else {
                        kind::FREE
                    },
                    ..g
                })
                .collect();
            // Contacts name the previous frame's ids where there was one,
            // so a changed id makes unknown contacts.
            let named = if f > 0 { &frames[f - 1].0 } else { ids };
            let c = contacts(named, &mut rng);
            let fresh = both(&mut reused, &g, &c);
            let header = FrameHeader::default();
            let frame = Frame {
                header: &header,
                grains: &g,
                contacts: &c,
            };
            let fits = checked.map_fits_all(&g);
            checked.compute_with_map_check(&frame, fits);
            for t in [&reused, &checked] {
                for k in 0..g.len() {
                    assert_eq!(t.force_moment(k), fresh.force_moment(k), "frame {f}");
                    assert_eq!(t.spin_moment(k), fresh.spin_moment(k), "frame {f}");
                }
                assert_eq!(t.dissipation, fresh.dissipation, "frame {f}");
                assert_eq!(t.unknown_contacts, fresh.unknown_contacts, "frame {f}");
            }
            if f == 3 {
                assert!(fresh.unknown_contacts > 0);
            }
            if f == 5 {
                // The kinds changed, not the ids: a plate grain now is free.
                assert!(!fits);
                assert_ne!(fresh.force_moment(3), [0.0; 9]);
            }
        }
    }

    #[test]
    fn a_grain_s_terms_are_its_contacts_force_moments() {
        // Independent check of one grain: the sum over its contacts of
        // F ⊗ ℓ_i as grain i and −F ⊗ ℓ_j as grain j, and half of each
        // contact's dissipation (all of it against a plate grain).
        let mut rng = Rng::new(8);
        let ids: Vec<u32> = (0..30u32).map(|k| 29 - k).collect();
        let g = grains(&ids);
        let c = contacts(&ids, &mut rng);
        let mut t = GrainTerms::new();
        let fresh = both(&mut t, &g, &c);
        let rec = 5;
        let id = ids[rec];
        let plate = |id: u32| g[ids.iter().position(|&x| x == id).unwrap()].kind != kind::FREE;
        let (mut m, mut spin, mut chi) = ([0.0; 9], [0.0; 3], 0.0);
        for c in &c {
            for (me, other, sign, l) in [(c.i, c.j, 1.0, c.branch_i), (c.j, c.i, -1.0, c.branch_j)]
            {
                if me == id {
                    for a in 0..3 {
                        for b in 0..3 {
                            m[3 * a + b] += sign * c.force[a] * l[b];
                        }
                    }
                    // τ_k = Σ ε_kab ℓ_a F_b ℓ_y, F the force on this grain.
                    let f = c.force.map(|x| sign * x);
                    for k in 0..3 {
                        let (a, b) = ((k + 1) % 3, (k + 2) % 3);
                        spin[k] += (l[a] * f[b] - l[b] * f[a]) * l[1];
                    }
                    chi += if plate(other) { 1.0 } else { 0.5 } * c.dissipation;
                }
            }
        }
        for k in 0..9 {
            assert!((fresh.force_moment(rec)[k] - m[k]).abs() < 1e-12, "{k}");
        }
        for k in 0..3 {
            assert!((fresh.spin_moment(rec)[k] - spin[k]).abs() < 1e-12, "{k}");
        }
        assert_ne!(spin, [0.0; 3]);
        assert!((fresh.dissipation[rec] - chi).abs() < 1e-12);
        // A plate grain gets nothing.
        assert_eq!(fresh.force_moment(3), [0.0; 9]);
        assert_eq!(fresh.spin_moment(3), [0.0; 3]);
        assert_eq!(fresh.dissipation[3], 0.0);
    }
}
