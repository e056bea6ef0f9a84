//! The simulation state and the order of one velocity-Verlet step (simulator/README.md, Integration
//! and Scenes). The physics it orders lives in named modules: the integrator's
//! half-kicks and drift in [`crate::integrate`], the contact law in
//! [`crate::contact`] (the flat walls in [`crate::contact::wall`]), the
//! energy ledger in [`crate::ledger`], the neighbour list in
//! [`crate::neighbor`], the diagnosis of a blown-up step in `diagnostics`.
//!
//! Grain data are struct-of-arrays. One step is
//! 1. half-kick and drift (free grains), rigid motion of the plates;
//! 2. a Verlet-list rebuild when some grain moved more than half the skin;
//! 3. pair forces over the half list (each pair once, with its history);
//! 4. per-grain gather of the pair forces in a fixed order, walls, gravity,
//!    second half-kick, and fixed-size chunk partial sums for the ledger;
//! 5. plate forces, external work, servo update.
//!
//! The physics a scene needs is chosen by generics (the contact law as a
//! [`ContactModel`] type, `GRAVITY`, `RECORD`, and `FRICTION` in the drift), so
//! disabled physics costs nothing in the loops.
//! Every reduction runs over fixed chunks combined in a fixed order, and every
//! per-grain sum in list order, so the trajectory is bitwise identical for any
//! number of threads.
//!
//! Velocity-dependent forces use the half-step velocities `v(t + Δt/2)`, as in
//! LAMMPS. The pair pass and the gather stay fused loops over the grains,
//! calling `#[inline(always)]` kernels of those modules.

use crate::contact::wall::{wall_contact, WallContact};
use crate::contact::{
    self, ContactLaw, ContactModel, Dissipation, HertzTsuji, HertzTsujiMindlin, History, PairConst,
    Spring,
};
use crate::integrate;
use crate::isa::Isa;
use crate::ledger;
use crate::material::Material;
use crate::math::lanes::{self, Lane, LaneMask, LaneVect, F, LANES};
use crate::math::{Dim, Vect};
use crate::neighbor::{shift_table, BuildGeometry, NeighborList, IMAGE_CODES};
use crate::setup::{Drive, Kind, Setup, SetupError, Wall};
use crate::team::Team;

/// Grains per reduction chunk (fixed, independent of the thread count).
pub const CHUNK: usize = 256;

mod diagnostics;
mod state;
pub use diagnostics::{StepError, MAX_OVERLAP_FRACTION};
pub use state::{HistoryState, SpringState, SystemState};

pub use crate::ledger::{Cumulative, Stored};

/// The contact sums every pass adds up: dissipation by mechanism, the
/// stored elastic energies and the number of touching contacts.
#[derive(Clone, Copy, Debug, Default)]
struct ContactSums {
    diss: Dissipation,
    normal_energy: f64,
    tangential_energy: f64,
    contacts: u64,
}

impl ContactSums {
    /// Adds one touching contact.
    #[inline(always)]
    fn add_contact(&mut self, d: &Dissipation, normal_energy: f64, tangential_energy: f64) {
        self.add(&ContactSums {
            diss: *d,
            normal_energy,
            tangential_energy,
            contacts: 1,
        });
    }

    /// Adds another's sums, field by field.
    #[inline(always)]
    fn add(&mut self, o: &ContactSums) {
        self.diss.dashpot += o.diss.dashpot;
        self.diss.slip += o.diss.slip;
        self.diss.stiffness += o.diss.stiffness;
        self.normal_energy += o.normal_energy;
        self.tangential_energy += o.tangential_energy;
        self.contacts += o.contacts;
    }

    /// Adds an opening contact's dissipation (its last dashpot and the
    /// stiffness change; no slip, no stored energy, not touching).
    #[inline(always)]
    fn add_opened(&mut self, d: &Dissipation) {
        self.diss.dashpot += d.dashpot;
        self.diss.stiffness += d.stiffness;
    }
}

/// Per-grain accumulator written by the pair pass.
#[derive(Clone, Copy, Debug, Default)]
struct GrainAcc<D: Dim> {
    force: D::Vector,
    torque: D::AngVector,
    sums: ContactSums,
}

/// Per-chunk partial sums of the gather pass.
#[derive(Clone, Copy, Debug, Default)]
struct Partial<D: Dim> {
    sums: ContactSums,
    kinetic: f64,
    rotational: f64,
    bottom_force: D::Vector,
    top_force: D::Vector,
    bad: bool,
}

/// State of the two rigid plates.
#[derive(Clone, Copy, Debug, Default)]
pub struct Plates<D: Dim> {
    /// Force of the free grains on the bottom plate.
    pub bottom_force: D::Vector,
    /// Force of the free grains on the top plate (y positive up).
    pub top_force: D::Vector,
    /// Top plate y velocity used over the last drift.
    pub top_velocity: f64,
    /// Servo target force `P L_x L_z` (`P L_x` in 2D).
    pub target_force: f64,
    /// Top plate displacement since the start.
    pub top_displacement: f64,
    /// Bottom plate x displacement since the start.
    pub bottom_displacement: f64,
    /// Initial gap between the inner faces of the plates.
    pub initial_gap: f64,
    /// Whether the scene has plates.
    pub present: bool,
}

/// The simulation.
pub struct System<D: Dim> {
    /// Grain ids (storage order).
    pub id: Vec<u32>,
    /// Grain kinds.
    pub kind: Vec<Kind>,
    /// Radii.
    pub radius: Vec<f64>,
    /// Masses (plate grains: their own mass, unused).
    pub mass: Vec<f64>,
    inv_mass: Vec<f64>,
    inv_inertia: Vec<f64>,
    /// Positions (wrapped into the box at every rebuild).
    pub pos: Vec<D::Vector>,
    /// Velocities (full step after [`System::step`]).
    pub vel: Vec<D::Vector>,
    /// Angular velocities.
    pub omega: Vec<D::AngVector>,
    force: Vec<D::Vector>,
    torque: Vec<D::AngVector>,
    image_count: Vec<[i32; 3]>,
    pos_at_build: Vec<D::Vector>,
    nl: NeighborList,
    hist: Vec<History<D::Vector>>,
    spring: Vec<Spring<D::Vector>>,
    pair_const: Vec<PairConst>,
    pair_force: Vec<D::Vector>,
    pair_torque: Vec<D::AngVector>,
    pair_diss: Vec<Dissipation>,
    touch: Vec<Touch<D>>,
    opened: Vec<Opened>,
    old_nl: NeighborList,
    old_hist: Vec<History<D::Vector>>,
    old_spring: Vec<Spring<D::Vector>>,
    keep: Vec<(u32, u32)>,
    acc: Vec<GrainAcc<D>>,
    partials: Vec<Partial<D>>,
    disp_partials: Vec<f64>,
    walls: Vec<Wall>,
    wall_hist: Vec<History<D::Vector>>,
    wall_spring: Vec<Spring<D::Vector>>,
    law: ContactLaw,
    /// Material.
    pub material: Material,
    /// Drive.
    pub drive: Drive<D>,
    /// Box lengths.
    pub box_lengths: D::Vector,
    /// Periodic axes.
    pub periodic: [bool; 3],
    shifts: [D::Vector; IMAGE_CODES],
    skin: f64,
    /// Plate state.
    pub plates: Plates<D>,
    /// Cumulative ledger terms.
    pub cumulative: Cumulative,
    last: Partial<D>,
    /// Steps done.
    pub step: u64,
    /// Simulated time.
    pub time: f64,
    /// Neighbour-list rebuilds done.
    pub rebuilds: u64,
    friction: bool,
    gravity: bool,
    record: bool,
    /// The threads and the grains each owns in every pass.
    team: Team,
    isa: Isa,
    /// Whether a top plate (hence the servo) is present.
    has_top_plate: bool,
    /// The most pairs the neighbour list may hold, and what set it
    /// ([`System::with_memory`]).
    pair_budget: (usize, String),
}

/// Read-only context of the pair pass.
struct PairCtx<'a, D: Dim> {
    start: &'a [u32],
    entries: &'a [crate::neighbor::Neighbor],
    pos: &'a [D::Vector],
    vel: &'a [D::Vector],
    omega: &'a [D::AngVector],
    radius: &'a [f64],
    pair_const: &'a [PairConst],
    shifts: &'a [D::Vector; IMAGE_CODES],
    law: ContactLaw,
    isa: Isa,
}

/// Mutable pair-pass slices for a range of grains.
struct PairOut<'a, D: Dim> {
    acc: &'a mut [GrainAcc<D>],
    hist: &'a mut [History<D::Vector>],
    spring: &'a mut [Spring<D::Vector>],
    force: &'a mut [D::Vector],
    torque: &'a mut [D::AngVector],
    diss: &'a mut [Dissipation],
    touch: &'a mut [Touch<D>],
    opened: &'a mut [Opened],
}

/// Memory a listed pair costs a run, in bytes (histories, pair constants
/// and forces, the old list's copy, the pair pass's scratch): the basis of
/// the memory estimate and of the neighbour list's pair budget.
pub const PAIR_BYTES: usize = 160;

/// Grains per block of the pair leaf: the block's touching pairs are
/// compacted, evaluated in batches and accumulated before the next block
/// (its scratch stays in cache).
const PAIR_BLOCK: usize = 64;

/// A listed pair found touching (`δ > 0`) by the pair pass's first phase.
#[derive(Clone, Copy, Debug, Default)]
struct Touch<D: Dim> {
    /// Entry index, relative to the leaf's first entry.
    kk: u32,
    /// Grain i (storage index).
    i: u32,
    /// Grain j.
    j: u32,
    /// `x_i − x_j` at the pair's image.
    dx: D::Vector,
    /// `|dx|²`.
    d2: f64,
}

/// A listed pair that opened on this step: its entry (relative to the
/// leaf's first) and the dissipation booked ([`contact::open`]).
#[derive(Clone, Copy, Debug, Default)]
struct Opened {
    kk: u32,
    i: u32,
    diss: Dissipation,
}

/// Serial pair forces of grains `lo..hi` (the recursion's leaf), block by
/// block of [`PAIR_BLOCK`] grains in three phases:
/// 1. every listed pair: the separation, the touching test, the opening
///    booking of pairs that separated; touching pairs are compacted in list
///    order;
/// 2. the touching pairs in batches of [`LANES`] through
///    [`contact::batch::evaluate`] (dispatched to AVX-512 or AVX2 where the
///    machine has them; on the baseline pair by pair through
///    [`contact::batch::pair`]), the histories and pair forces scattered back;
/// 3. on the way, each grain's sums, merged with the openings in list order.
///
/// Every grain's sums run over its pairs in list order with the same
/// operations as the scalar path ([`contact::batch::pair`]), so the results
/// are bit for bit those of a pair-by-pair loop, on every instruction set.
fn pair_leaf<D: Dim, M: ContactModel, const RECORD: bool>(
    ctx: &PairCtx<'_, D>,
    lo: usize,
    hi: usize,
    out: PairOut<'_, D>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn avx512<D: Dim, M: ContactModel, const RECORD: bool>(
            ctx: &PairCtx<'_, D>,
            lo: usize,
            hi: usize,
            out: PairOut<'_, D>,
        ) {
            pair_leaf_body::<D, M, RECORD, true, lanes::F512>(ctx, lo, hi, out)
        }
        #[target_feature(enable = "avx2")]
        fn avx2<D: Dim, M: ContactModel, const RECORD: bool>(
            ctx: &PairCtx<'_, D>,
            lo: usize,
            hi: usize,
            out: PairOut<'_, D>,
        ) {
            pair_leaf_body::<D, M, RECORD, true, F>(ctx, lo, hi, out)
        }
        match ctx.isa {
            #[allow(unsafe_code)]
            // SAFETY: a `#[target_feature(enable = "avx512f")]` function is
            // sound to call on a CPU with AVX-512F, which the system checked
            // when it chose `ctx.isa` (`Isa::supported`).
            Isa::Avx512 => return unsafe { avx512::<D, M, RECORD>(ctx, lo, hi, out) },
            #[allow(unsafe_code)]
            // SAFETY: as above, for AVX2.
            Isa::Avx2 => return unsafe { avx2::<D, M, RECORD>(ctx, lo, hi, out) },
            Isa::Baseline => {}
        }
    }
    // Without wide registers the lanes cost more than they save: the
    // baseline evaluates pair by pair (the same results, bit for bit).
    pair_leaf_body::<D, M, RECORD, false, F>(ctx, lo, hi, out)
}

#[inline(always)]
fn pair_leaf_body<D: Dim, M: ContactModel, const RECORD: bool, const LANED: bool, L: Lane>(
    ctx: &PairCtx<'_, D>,
    lo: usize,
    hi: usize,
    out: PairOut<'_, D>,
) {
    let base = ctx.start[lo] as usize;
    let law = &ctx.law;
    let mut b0 = lo;
    while b0 < hi {
        let b1 = (b0 + PAIR_BLOCK).min(hi);
        // Scratch of the block: the start of the leaf's, reused by every
        // block (it stays in cache; a block has no more touching or opened
        // pairs than entries, and no more entries than its leaf).
        let touch = &mut *out.touch;
        let opened = &mut *out.opened;
        let (mut nt, mut no) = (0usize, 0usize);
        // Phase 1.
        for i in b0..b1 {
            out.acc[i - lo] = GrainAcc::<D>::default();
            let xi = ctx.pos[i];
            let ri = ctx.radius[i];
            for k in ctx.start[i] as usize..ctx.start[i + 1] as usize {
                let e = ctx.entries[k];
                let j = e.j as usize;
                let kk = k - base;
                let dx = xi - ctx.pos[j] + ctx.shifts[e.image as usize];
                let rs = ri + ctx.radius[j];
                let d2 = dx.norm2();
                // Touching: δ = r_i + r_j − √d² > 0. Below rs²(1 − 1e-12),
                // √d² < rs(1 − 5e-13) rounds below rs for certain; only
                // the band under rs² (d² < rs² can still round to δ = 0)
                // takes the square root here (phase 2 takes every touching
                // pair's, eight at a time).
                // The band test is one sign test (one rarely taken branch):
                // (d² − lo)(d² − rs²) < 0 exactly when lo < d² < rs² (the
                // factors are exact or far from underflow).
                let rs2 = rs * rs;
                let lo = rs2 * (1.0 - 1e-12);
                let mut touching = d2 <= lo;
                if (d2 - lo) * (d2 - rs2) < 0.0 {
                    // A call, not a select: computed for every pair, the
                    // square root would sit in the chain of the compacted
                    // count (measured: the hottest instructions of the loop).
                    touching = in_band_touching(d2, rs);
                }
                // A pair not touching has a zero pair force (the gather
                // then needs no contact test): a pair apart on the last step
                // has it already (zero since the list was built), one that
                // opens now gets it below, and phase 2 overwrites the
                // touching pairs'.
                if RECORD {
                    out.diss[kk] = Dissipation::default();
                }
                touch[nt] = Touch {
                    kk: kk as u32,
                    i: i as u32,
                    j: j as u32,
                    dx,
                    d2,
                };
                nt += usize::from(touching);
                let h = &mut out.hist[kk];
                // One rarely taken branch (`&`, not `&&`: no branch on the
                // unpredictable touching test).
                if !touching & (h.overlap > 0.0) {
                    // The contact opens on this step.
                    let vtr = ctx.vel[i] - ctx.vel[j];
                    let v_old = if M::FRICTION {
                        contact::batch::through_old::<D>(
                            law.dt,
                            dx,
                            rs,
                            (ri, ctx.radius[j]),
                            vtr,
                            (ctx.omega[i], ctx.omega[j]),
                            h.overlap,
                        )
                    } else {
                        vtr
                    };
                    let mut dummy = Spring::default();
                    let sp = if M::FRICTION {
                        &mut out.spring[kk]
                    } else {
                        &mut dummy
                    };
                    let dd = contact::open::<D::Vector, M>(law, v_old, h, sp);
                    out.force[kk] = D::Vector::default();
                    if M::FRICTION {
                        out.torque[kk] = D::AngVector::default();
                    }
                    if RECORD {
                        out.diss[kk] = dd;
                    }
                    opened[no] = Opened {
                        kk: kk as u32,
                        i: i as u32,
                        diss: dd,
                    };
                    no += 1;
                }
            }
        }
        // Phases 2 and 3.
        let mut oc = 0;
        let book_opened = |upto: u32, oc: &mut usize, acc: &mut [GrainAcc<D>]| {
            while *oc < no && opened[*oc].kk < upto {
                let o = opened[*oc];
                acc[o.i as usize - lo].sums.add_opened(&o.diss);
                *oc += 1;
            }
        };
        if !LANED {
            for t in &touch[..nt] {
                let (i, j, kk) = (t.i as usize, t.j as usize, t.kk as usize);
                let mut dummy = Spring::default();
                let sp = if M::FRICTION {
                    &mut out.spring[kk]
                } else {
                    &mut dummy
                };
                let (o, ti, tj) = contact::batch::pair::<D, M>(
                    law,
                    t.dx,
                    t.d2.sqrt(),
                    (ctx.radius[i], ctx.radius[j]),
                    (ctx.vel[i], ctx.vel[j]),
                    (ctx.omega[i], ctx.omega[j]),
                    ctx.pair_const[base + kk],
                    &mut out.hist[kk],
                    sp,
                );
                out.force[kk] = o.force;
                if M::FRICTION {
                    out.torque[kk] = tj;
                }
                if RECORD {
                    out.diss[kk] = o.dissipation;
                }
                book_opened(t.kk, &mut oc, out.acc);
                let a = &mut out.acc[i - lo];
                a.force += o.force;
                if M::FRICTION {
                    a.torque += ti;
                }
                a.sums
                    .add_contact(&o.dissipation, o.normal_energy, o.tangential_energy);
            }
            book_opened(u32::MAX, &mut oc, out.acc);
            b0 = b1;
            continue;
        }
        for c0 in (0..nt).step_by(LANES) {
            let m = LANES.min(nt - c0);
            let batch =
                gather_batch::<D, M, L>(ctx, base, &touch[c0..c0 + m], out.hist, out.spring);
            let r = contact::batch::evaluate::<D, M, L>(law, &batch);
            // Each result leaves its register once, whole; the lanes are
            // then read from memory.
            let (force, damping) = (r.force.unpack(), r.damping.unpack());
            let (overlap, sliding) = (r.overlap.to_array(), r.sliding.to_array());
            let (spring_force, inv_radius) =
                (r.spring.force.unpack(), r.spring.inv_radius.to_array());
            let (torque_i, torque_j) = (r.torque_i.unpack(), r.torque_j.unpack());
            let (dashpot, slip, stiffness) = (
                r.dashpot.to_array(),
                r.slip.to_array(),
                r.stiffness.to_array(),
            );
            let (normal_energy, tangential_energy) =
                (r.normal_energy.to_array(), r.tangential_energy.to_array());
            for (l, t) in touch[c0..c0 + m].iter().enumerate() {
                let kk = t.kk as usize;
                let h = &mut out.hist[kk];
                h.damping = damping[l];
                h.overlap = overlap[l];
                out.force[kk] = force[l];
                if M::FRICTION {
                    h.sliding = sliding[l];
                    out.spring[kk] = Spring {
                        force: spring_force[l],
                        inv_radius: inv_radius[l],
                    };
                    out.torque[kk] = torque_j[l];
                }
                let dd = Dissipation {
                    dashpot: dashpot[l],
                    slip: slip[l],
                    stiffness: stiffness[l],
                };
                if RECORD {
                    out.diss[kk] = dd;
                }
                book_opened(t.kk, &mut oc, out.acc);
                let a = &mut out.acc[t.i as usize - lo];
                a.force += force[l];
                if M::FRICTION {
                    a.torque += torque_i[l];
                }
                a.sums
                    .add_contact(&dd, normal_energy[l], tangential_energy[l]);
            }
        }
        book_opened(u32::MAX, &mut oc, out.acc);
        b0 = b1;
    }
}

/// Whether a pair in the rounding band under `rs²` touches: `√d² < rs`
/// (phase 1 of [`pair_leaf`]; rarely called, and kept out of line so that
/// the compiler branches around it).
#[cold]
#[inline(never)]
fn in_band_touching(d2: f64, rs: f64) -> bool {
    d2.sqrt() < rs
}

/// The batch of touching pairs `touch` (at most [`LANES`]; missing lanes
/// repeat the last pair, their results unused). Each lane array is built
/// from its eight scalars in registers ([`F::from_lanes`]): stores of single
/// lanes read back as a whole register would stall on store forwarding.
#[inline(always)]
fn gather_batch<D: Dim, M: ContactModel, L: Lane>(
    ctx: &PairCtx<'_, D>,
    base: usize,
    touch: &[Touch<D>],
    hist: &[History<D::Vector>],
    spring: &[Spring<D::Vector>],
) -> contact::batch::Input<D, L> {
    let last = touch.len() - 1;
    let t: [&Touch<D>; LANES] = lanes::map(|l| &touch[l.min(last)]);
    let i = lanes::map(|l| t[l].i as usize);
    let j = lanes::map(|l| t[l].j as usize);
    let kk = lanes::map(|l| t[l].kk as usize);
    let pc = lanes::map(|l| ctx.pair_const[base + kk[l]]);
    let (wi, wj, spring) = if M::FRICTION {
        (
            D::LaneAng::<L>::from_lanes(|l| ctx.omega[i[l]]),
            D::LaneAng::<L>::from_lanes(|l| ctx.omega[j[l]]),
            contact::batch::SpringLanes {
                force: D::LaneVector::<L>::from_lanes(|l| spring[kk[l]].force),
                inv_radius: L::from_lanes(|l| spring[kk[l]].inv_radius),
            },
        )
    } else {
        (
            D::LaneAng::<L>::zero(),
            D::LaneAng::<L>::zero(),
            contact::batch::SpringLanes {
                force: D::LaneVector::<L>::zero(),
                inv_radius: L::splat(0.0),
            },
        )
    };
    contact::batch::Input::<D, L> {
        dx: D::LaneVector::<L>::from_lanes(|l| t[l].dx),
        d: L::from_lanes(|l| t[l].d2).sqrt(),
        ri: L::from_lanes(|l| ctx.radius[i[l]]),
        rj: L::from_lanes(|l| ctx.radius[j[l]]),
        vi: D::LaneVector::<L>::from_lanes(|l| ctx.vel[i[l]]),
        vj: D::LaneVector::<L>::from_lanes(|l| ctx.vel[j[l]]),
        wi,
        wj,
        rstar: L::from_lanes(|l| pc[l].rstar),
        damping_prefactor: L::from_lanes(|l| pc[l].damping_prefactor),
        old_overlap: L::from_lanes(|l| hist[kk[l]].overlap),
        old_damping: D::LaneVector::<L>::from_lanes(|l| hist[kk[l]].damping),
        spring,
    }
}

impl<D: Dim> System<D> {
    /// Builds the system from a validated setup with `threads` worker threads
    /// (0: rayon's default) and evaluates the initial forces. The neighbour
    /// list may use the machine's memory ([`System::with_memory`]).
    pub fn new(setup: &Setup<D>, threads: usize) -> Result<Self, SetupError> {
        let limit = crate::check::machine_memory().map(|m| (m, "the machine's memory"));
        Self::with_memory(setup, threads, limit)
    }

    /// [`System::new`] with the neighbour list limited to the pairs `limit`
    /// bytes hold (with what set it: `--max-memory`, the machine's memory);
    /// `None`: no limit.
    pub fn with_memory(
        setup: &Setup<D>,
        threads: usize,
        limit: Option<(f64, &str)>,
    ) -> Result<Self, SetupError> {
        setup.validate()?;
        let mut grains = setup.grains.clone();
        // Spatial order (y slabs, then z, then x) for memory locality; deterministic.
        let key = |p: &D::Vector| {
            let b = |k: usize| {
                if k < D::DIM {
                    (p.get(k) / 2.0).floor() as i64
                } else {
                    0
                }
            };
            (b(1), b(2), b(0))
        };
        grains.sort_by(|a, b| {
            key(&a.position)
                .cmp(&key(&b.position))
                .then(a.id.cmp(&b.id))
        });
        let n = grains.len();
        let rho = setup.material.density;
        let mut sys_mass = Vec::with_capacity(n);
        let mut inv_mass = Vec::with_capacity(n);
        let mut inv_inertia = Vec::with_capacity(n);
        let mut radius = Vec::with_capacity(n);
        for g in &grains {
            let r = 0.5 * g.diameter;
            let m = rho * D::grain_volume(r);
            radius.push(r);
            sys_mass.push(m);
            if g.kind == Kind::Free {
                inv_mass.push(1.0 / m);
                inv_inertia.push(1.0 / (D::INERTIA_FACTOR * m * r * r));
            } else {
                inv_mass.push(0.0);
                inv_inertia.push(0.0);
            }
        }
        // Friction needs a tangential sub-model; with none (or μ_g = 0) the
        // frictionless law runs.
        let friction = setup.material.friction > 0.0
            && setup.material.contact.tangential == contact::TangentialChoice::Mindlin;
        let gravity = setup.drive.gravity.norm2() > 0.0;
        let threads = if threads == 0 {
            rayon::current_num_threads()
        } else {
            threads
        };
        let team = Team::new(threads, n, CHUNK).map_err(|what| SetupError::Invalid { what })?;
        let bottom_v = -setup.drive.bottom_velocity;
        let mut vel: Vec<D::Vector> = grains.iter().map(|g| g.velocity).collect();
        let mut omega: Vec<D::AngVector> = grains.iter().map(|g| g.angular_velocity).collect();
        for (i, g) in grains.iter().enumerate() {
            match g.kind {
                Kind::Free => {}
                Kind::BottomPlate => {
                    vel[i] = D::unit(0) * bottom_v;
                    omega[i] = D::AngVector::default();
                }
                Kind::TopPlate => {
                    vel[i] = D::Vector::default();
                    omega[i] = D::AngVector::default();
                }
            }
        }
        let mean_d = setup.mean_diameter();
        let has_bottom = grains.iter().any(|g| g.kind == Kind::BottomPlate);
        let has_top = grains.iter().any(|g| g.kind == Kind::TopPlate);
        let cross_section: f64 = (0..D::DIM)
            .filter(|&k| k != 1)
            .map(|k| setup.box_lengths.get(k))
            .product();
        let initial_gap = if has_bottom && has_top {
            let top = grains
                .iter()
                .filter(|g| g.kind == Kind::TopPlate)
                .map(|g| g.position.get(1) - 0.5 * g.diameter)
                .fold(f64::INFINITY, f64::min);
            let bot = grains
                .iter()
                .filter(|g| g.kind == Kind::BottomPlate)
                .map(|g| g.position.get(1) + 0.5 * g.diameter)
                .fold(f64::NEG_INFINITY, f64::max);
            top - bot
        } else {
            0.0
        };
        let nchunks = n.div_ceil(CHUNK).max(1);
        let nw = setup.walls.len();
        let mut s = Self {
            id: grains.iter().map(|g| g.id).collect(),
            kind: grains.iter().map(|g| g.kind).collect(),
            radius,
            mass: sys_mass,
            inv_mass,
            inv_inertia,
            pos: grains.iter().map(|g| g.position).collect(),
            vel,
            omega,
            force: vec![D::Vector::default(); n],
            torque: vec![D::AngVector::default(); n],
            image_count: vec![[0; 3]; n],
            pos_at_build: Vec::new(),
            nl: NeighborList::default(),
            hist: Vec::new(),
            spring: Vec::new(),
            pair_const: Vec::new(),
            pair_force: Vec::new(),
            pair_torque: Vec::new(),
            pair_diss: Vec::new(),
            touch: Vec::new(),
            opened: Vec::new(),
            old_nl: NeighborList::default(),
            old_hist: Vec::new(),
            old_spring: Vec::new(),
            keep: Vec::new(),
            acc: vec![GrainAcc::default(); n],
            partials: vec![Partial::default(); nchunks],
            disp_partials: vec![0.0; nchunks],
            walls: setup.walls.clone(),
            // One slot per grain and wall (one unused slot when there are no
            // walls, so that the chunked passes zip uniformly).
            wall_hist: vec![History::default(); n * nw.max(1)],
            wall_spring: vec![Spring::default(); n * nw.max(1)],
            law: setup.material.contact_law(setup.dt),
            material: setup.material,
            drive: setup.drive,
            box_lengths: setup.box_lengths,
            periodic: setup.periodic,
            shifts: shift_table::<D>(setup.box_lengths),
            skin: setup.skin * mean_d,
            plates: Plates {
                target_force: setup.drive.pressure * cross_section,
                initial_gap,
                present: has_bottom || has_top,
                ..Plates::default()
            },
            cumulative: Cumulative::default(),
            last: Partial::default(),
            step: 0,
            time: 0.0,
            rebuilds: 0,
            friction,
            gravity,
            record: false,
            team,
            isa: Isa::detect(),
            has_top_plate: false,
            pair_budget: match limit {
                Some((bytes, what)) => ((bytes / PAIR_BYTES as f64) as usize, what.to_string()),
                None => (usize::MAX, String::new()),
            },
        };
        s.has_top_plate = s.kind.contains(&Kind::TopPlate);
        s.rebuild().map_err(|e| SetupError::Invalid {
            what: e.to_string(),
        })?;
        // Initial forces F(0): evaluated with Δt = 0 so that no spring increment
        // and no dissipation are booked for a step that did not happen.
        let law = s.law;
        s.law.dt = 0.0;
        let r = s.team.entry().install(|| s.forces_dispatch(false));
        s.law = law;
        if let Err(e) = r {
            return Err(SetupError::Invalid {
                what: e.to_string(),
            });
        }
        s.plates.bottom_force = s.last.bottom_force;
        s.plates.top_force = s.last.top_force;
        if has_top {
            s.plates.top_velocity =
                (s.plates.top_force.get(1) - s.plates.target_force) / s.drive.servo_damping;
        }
        Ok(s)
    }

    /// Number of grains (free and plate).
    pub fn len(&self) -> usize {
        self.pos.len()
    }
    /// True when there are no grains.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }
    /// Number of worker threads.
    pub fn threads(&self) -> usize {
        self.team.threads()
    }

    /// Gives each thread its grains for the passes of the coming steps:
    /// whole chunks, balanced by a grain's cost (its listed pairs, and the
    /// gather and drift of the grain itself, about two pairs' worth).
    pub(crate) fn balance_team(&mut self) {
        let start = &self.nl.start;
        if start.len() == self.len() + 1 {
            self.team.balance(self.len(), CHUNK, |i| {
                u64::from(start[i + 1] - start[i]) + 2
            });
        }
    }
    /// The instruction set of the pair pass ([`Isa::detect`] by default).
    pub fn isa(&self) -> Isa {
        self.isa
    }
    /// Runs the pair pass with `isa` from now on (the results do not
    /// change: [`crate::isa`]); `false`, and no change, when this CPU cannot.
    pub fn set_isa(&mut self, isa: Isa) -> bool {
        let ok = isa.supported();
        if ok {
            self.isa = isa;
        }
        ok
    }
    /// Whether tangential friction is simulated.
    pub fn has_friction(&self) -> bool {
        self.friction
    }
    /// Whether gravity is simulated.
    pub fn has_gravity(&self) -> bool {
        self.gravity
    }
    /// Time step.
    pub fn dt(&self) -> f64 {
        self.law.dt
    }
    /// Number of free grains.
    pub fn free_count(&self) -> usize {
        self.kind.iter().filter(|k| **k == Kind::Free).count()
    }
    /// Contacts with positive overlap after the last force evaluation.
    pub fn contact_count(&self) -> u64 {
        self.last.sums.contacts
    }
    /// Energy dissipated over the last step, by mechanism.
    pub fn last_step_dissipation(&self) -> Dissipation {
        self.last.sums.diss
    }
    /// Current force on every grain (storage order).
    pub fn forces(&self) -> &[D::Vector] {
        &self.force
    }
    /// Current torque on every grain.
    pub fn torques(&self) -> &[D::AngVector] {
        &self.torque
    }
    /// Current gap between the inner faces of the plates.
    pub fn plate_gap(&self) -> f64 {
        self.plates.initial_gap + self.plates.top_displacement
    }
    /// Whether per-contact dissipation records are on ([`System::set_record`]).
    pub fn recording(&self) -> bool {
        self.record
    }
    /// Enables per-contact dissipation records (for frames).
    pub fn set_record(&mut self, on: bool) {
        self.record = on;
        // The pair pass expects the records to be sized to the list when on
        // and empty when off (it splits them with the list); clearing keeps
        // the capacity, so toggling allocates nothing after the first time.
        if !on {
            self.pair_diss.clear();
        } else if self.pair_diss.len() != self.nl.len() {
            self.pair_diss.clear();
            self.pair_diss.resize(self.nl.len(), Dissipation::default());
        }
    }

    /// Stored energies now (velocities at full step).
    pub fn stored(&self) -> Stored {
        let gravitational = if self.gravity {
            self.gravitational_energy()
        } else {
            0.0
        };
        Stored {
            kinetic: self.last.kinetic,
            rotational: self.last.rotational,
            gravitational,
            normal_elastic: self.last.sums.normal_energy,
            tangential_elastic: self.last.sums.tangential_energy,
        }
    }

    fn gravitational_energy(&self) -> f64 {
        ledger::gravitational_energy::<D>(
            self.drive.gravity,
            self.box_lengths,
            &self.kind,
            &self.mass,
            &self.pos,
            &self.image_count,
            CHUNK,
        )
    }

    /// Unwrapped position of storage index `i`.
    pub fn unwrapped_position(&self, i: usize) -> D::Vector {
        let mut x = self.pos[i];
        for k in 0..D::DIM {
            x.set(
                k,
                x.get(k) + self.image_count[i][k] as f64 * self.box_lengths.get(k),
            );
        }
        x
    }

    /// Wraps positions, rebuilds the list and carries the contact histories
    /// over. A list over the pair budget leaves no pairs listed and fails.
    fn rebuild(&mut self) -> Result<(), StepError> {
        let l = self.box_lengths;
        for i in 0..self.len() {
            for k in 0..D::DIM {
                if self.periodic[k] {
                    let lk = l.get(k);
                    let x = self.pos[i].get(k);
                    let w = (x / lk).floor();
                    if w != 0.0 {
                        self.pos[i].set(k, x - w * lk);
                        self.image_count[i][k] += w as i32;
                    }
                }
            }
        }
        std::mem::swap(&mut self.nl, &mut self.old_nl);
        std::mem::swap(&mut self.hist, &mut self.old_hist);
        std::mem::swap(&mut self.spring, &mut self.old_spring);
        // Pairs in contact on the last step stay listed even if they moved
        // apart by more than the skin in one step, so that their opening is
        // booked (contact::open) on the next force evaluation.
        let mut keep = std::mem::take(&mut self.keep);
        keep.clear();
        if !self.old_nl.start.is_empty() {
            for i in 0..self.len() {
                for k in self.old_nl.start[i] as usize..self.old_nl.start[i + 1] as usize {
                    if self.old_hist[k].overlap > 0.0 {
                        keep.push((i as u32, self.old_nl.entries[k].j));
                    }
                }
            }
        }
        let built = self.nl.build::<D>(&BuildGeometry {
            pos: &self.pos,
            radius: &self.radius,
            kind: &self.kind,
            box_lengths: l,
            periodic: self.periodic,
            skin: self.skin,
            keep: &keep,
            parallel: self.team.parallel(),
            max_pairs: self.pair_budget.0,
        });
        self.keep = keep;
        let m = self.nl.len();
        self.hist.clear();
        self.hist.resize(m, History::default());
        if self.friction {
            self.spring.clear();
            self.spring.resize(m, Spring::default());
        }
        // Merge old rows into new rows (both sorted by j).
        if !self.old_nl.start.is_empty() {
            for i in 0..self.len() {
                let (a0, a1) = (
                    self.old_nl.start[i] as usize,
                    self.old_nl.start[i + 1] as usize,
                );
                let (b0, b1) = (self.nl.start[i] as usize, self.nl.start[i + 1] as usize);
                let (mut a, mut b) = (a0, b0);
                while a < a1 && b < b1 {
                    let (ja, jb) = (self.old_nl.entries[a].j, self.nl.entries[b].j);
                    if ja == jb {
                        self.hist[b] = self.old_hist[a];
                        if self.friction {
                            self.spring[b] = self.old_spring[a];
                        }
                        a += 1;
                        b += 1;
                    } else if ja < jb {
                        a += 1;
                    } else {
                        b += 1;
                    }
                }
            }
        }
        match self.friction {
            true => self.fill_pair_constants::<HertzTsujiMindlin>(),
            false => self.fill_pair_constants::<HertzTsuji>(),
        }
        self.pair_force.clear();
        self.pair_force.resize(m, D::Vector::default());
        if self.friction {
            self.pair_torque.clear();
            self.pair_torque.resize(m, D::AngVector::default());
        }
        if self.record {
            self.pair_diss.clear();
            self.pair_diss.resize(m, Dissipation::default());
        }
        self.pos_at_build.clear();
        self.pos_at_build.extend_from_slice(&self.pos);
        self.rebuilds += 1;
        self.balance_team();
        built.map_err(|_| {
            let (max, limit) = (self.pair_budget.0, self.pair_budget.1.clone());
            let rmax = self.radius.iter().copied().fold(0.0, f64::max);
            StepError::TooManyPairs {
                step: self.step,
                max,
                gib: (max as f64) * PAIR_BYTES as f64 / (1u64 << 30) as f64,
                bytes: PAIR_BYTES,
                limit,
                cutoff: 2.0 * rmax + self.skin,
                diameter: self.mean_diameter(),
            }
        })
    }

    /// Per-pair constants of the list under contact model `M`.
    fn fill_pair_constants<M: ContactModel>(&mut self) {
        self.pair_const.clear();
        for i in 0..self.len() {
            for e in &self.nl.entries[self.nl.start[i] as usize..self.nl.start[i + 1] as usize] {
                let j = e.j as usize;
                self.pair_const.push(PairConst::new::<M>(
                    &self.law,
                    self.radius[i],
                    self.radius[j],
                    self.inv_mass[i],
                    self.inv_mass[j],
                ));
            }
        }
    }

    /// Runs the force pass monomorphized for the scene: the contact law
    /// ([`HertzTsujiMindlin`] with friction, [`HertzTsuji`] without), gravity
    /// on or off, per-contact records on or off.
    fn forces_dispatch(&mut self, kick: bool) -> Result<(), StepError> {
        type F = HertzTsujiMindlin;
        type N = HertzTsuji;
        match (self.friction, self.gravity, self.record) {
            (true, true, true) => self.evaluate_forces::<F, true, true>(kick),
            (true, true, false) => self.evaluate_forces::<F, true, false>(kick),
            (true, false, true) => self.evaluate_forces::<F, false, true>(kick),
            (true, false, false) => self.evaluate_forces::<F, false, false>(kick),
            (false, true, true) => self.evaluate_forces::<N, true, true>(kick),
            (false, true, false) => self.evaluate_forces::<N, true, false>(kick),
            (false, false, true) => self.evaluate_forces::<N, false, true>(kick),
            (false, false, false) => self.evaluate_forces::<N, false, false>(kick),
        }
    }

    /// Advances one step.
    pub fn step(&mut self) -> Result<(), StepError> {
        self.advance(1, |_| {})
    }

    /// Advances `steps` steps, calling `each` after every one, on the
    /// team's threads: the steps run inside one entry into the thread pool,
    /// which costs the calling thread a hand-over and a wake-up (10–25 µs
    /// measured here, against 250 µs for a 2D 8 000-grain step on two
    /// threads); [`System::step`] pays it every step. Stops at the first
    /// error, with the steps before it done.
    pub fn advance(
        &mut self,
        steps: u64,
        mut each: impl FnMut(&Self) + Send,
    ) -> Result<(), StepError> {
        self.team.entry().install(|| {
            for _ in 0..steps {
                self.step_inner()?;
                each(self);
            }
            Ok(())
        })
    }

    fn step_inner(&mut self) -> Result<(), StepError> {
        match self.friction {
            true => self.drift::<true>(),
            false => self.drift::<false>(),
        }
        let max_disp2 = self.disp_partials.iter().copied().fold(0.0, f64::max);
        let half_skin = 0.5 * self.skin;
        if max_disp2 > half_skin * half_skin {
            // The guards (issue 24): a grain the list cannot follow, a grain
            // out of a box without plates; both before the build, whose
            // memory would grow with the box a blown-up grain spans.
            if max_disp2 > self.skin * self.skin {
                if let Some(e) = self.check_displacements() {
                    return Err(e);
                }
            }
            if let Some(e) = self.check_bounds() {
                return Err(e);
            }
            self.rebuild()?;
        }
        let old_bottom = self.plates.bottom_force;
        let old_top = self.plates.top_force;
        self.forces_dispatch(true)?;
        let dt = self.law.dt;
        let nb = self.last.bottom_force;
        let nt = self.last.top_force;
        let vb = -self.drive.bottom_velocity;
        let vt = self.plates.top_velocity;
        self.cumulative.book_step(
            (old_bottom.get(0), nb.get(0)),
            vb,
            (old_top.get(1), nt.get(1)),
            vt,
            dt,
            self.last.sums.diss,
        );
        self.plates.bottom_force = nb;
        self.plates.top_force = nt;
        self.plates.bottom_displacement += vb * dt;
        self.plates.top_displacement += vt * dt;
        if self.has_top_plate {
            self.plates.top_velocity =
                (nt.get(1) - self.plates.target_force) / self.drive.servo_damping;
        }
        self.step += 1;
        self.time += dt;
        Ok(())
    }

    /// Half-kick and drift of free grains; rigid plate motion ([`integrate::drift`]).
    fn drift<const FRICTION: bool>(&mut self) {
        let inputs = integrate::DriftInputs::<D> {
            force: &self.force,
            torque: &self.torque,
            kind: &self.kind,
            inv_mass: &self.inv_mass,
            inv_inertia: &self.inv_inertia,
            pos_at_build: &self.pos_at_build,
            bottom_velocity: D::unit(0) * (-self.drive.bottom_velocity),
            top_velocity: D::unit(1) * self.plates.top_velocity,
            dt: self.law.dt,
        };
        integrate::drift::<D, FRICTION, CHUNK>(
            &inputs,
            &mut self.pos,
            &mut self.vel,
            &mut self.omega,
            &mut self.disp_partials,
            &self.team,
        );
    }

    /// Pair forces, gather, walls, gravity and (if `kick`) the second half-kick.
    fn evaluate_forces<M: ContactModel, const GRAVITY: bool, const RECORD: bool>(
        &mut self,
        kick: bool,
    ) -> Result<(), StepError> {
        if self.touch.len() != self.nl.len() {
            // Scratch of the pair pass, sized with the list (after a build
            // or a restore; never inside a run of steps between builds).
            self.touch.resize(self.nl.len(), Touch::default());
            self.opened.resize(self.nl.len(), Opened::default());
        }
        let ctx = PairCtx::<D> {
            start: &self.nl.start,
            entries: &self.nl.entries,
            pos: &self.pos,
            vel: &self.vel,
            omega: &self.omega,
            radius: &self.radius,
            pair_const: &self.pair_const,
            shifts: &self.shifts,
            law: self.law,
            isa: self.isa,
        };
        {
            // Each thread's grains and their pairs (the pairs of grain
            // `lo` start at `start[lo]`).
            let team = &self.team;
            let at = |g: usize| ctx.start[g] as usize;
            let shares = team
                .split(&mut self.acc, 1)
                .zip(team.split_at(&mut self.hist, at))
                .zip(team.split_at(&mut self.spring, at))
                .zip(team.split_at(&mut self.pair_force, at))
                .zip(team.split_at(&mut self.pair_torque, at))
                .zip(team.split_at(&mut self.pair_diss, at))
                .zip(team.split_at(&mut self.touch, at))
                .zip(team.split_at(&mut self.opened, at))
                .into_shares();
            let bounds = team.bounds();
            team.run(|t| {
                let Some((((((((acc, hist), spring), force), torque), diss), touch), opened)) =
                    shares.take(t)
                else {
                    return;
                };
                let out = PairOut {
                    acc,
                    hist,
                    spring,
                    force,
                    torque,
                    diss,
                    touch,
                    opened,
                };
                pair_leaf::<D, M, RECORD>(&ctx, bounds[t], bounds[t + 1], out);
            });
        }

        // Gather pass.
        let dt = self.law.dt;
        let h = if kick { 0.5 * dt } else { 0.0 };
        let law = self.law;
        let g = self.drive.gravity;
        let walls = &self.walls;
        let nwp = walls.len().max(1);
        let lengths = self.box_lengths;
        let (acc, pf, pt, rs, rp) = (
            &self.acc,
            &self.pair_force,
            &self.pair_torque,
            &self.nl.rev_start,
            &self.nl.rev_pair,
        );
        let (kind, inv_mass, inv_inertia, mass, radius, pos) = (
            &self.kind,
            &self.inv_mass,
            &self.inv_inertia,
            &self.mass,
            &self.radius,
            &self.pos,
        );
        let force = &mut self.force;
        let torque = &mut self.torque;
        let vel = &mut self.vel;
        let omega = &mut self.omega;
        let wall_hist = &mut self.wall_hist;
        let wall_spring = &mut self.wall_spring;
        let partials = &mut self.partials;
        type Slices<'a, D> = (
            (
                (
                    (
                        (
                            (&'a mut Partial<D>, &'a mut [<D as Dim>::Vector]),
                            &'a mut [<D as Dim>::AngVector],
                        ),
                        &'a mut [<D as Dim>::Vector],
                    ),
                    &'a mut [<D as Dim>::AngVector],
                ),
                &'a mut [History<<D as Dim>::Vector>],
            ),
            &'a mut [Spring<<D as Dim>::Vector>],
        );
        let body = |(c, ((((((part, f), t), v), w), wh), ws)): (usize, Slices<'_, D>)| {
            let base = c * CHUNK;
            let mut p = Partial::<D>::default();
            for k in 0..f.len() {
                let i = base + k;
                let a = &acc[i];
                let mut fi = a.force;
                let mut ti = a.torque;
                for &pk in &rp[rs[i] as usize..rs[i + 1] as usize] {
                    let pk = pk as usize;
                    fi -= pf[pk];
                    if M::FRICTION {
                        ti += pt[pk];
                    }
                }
                p.sums.add(&a.sums);
                match kind[i] {
                    Kind::BottomPlate => {
                        p.bottom_force += fi;
                        f[k] = fi;
                        continue;
                    }
                    Kind::TopPlate => {
                        p.top_force += fi;
                        f[k] = fi;
                        continue;
                    }
                    Kind::Free => {}
                }
                // Flat walls (static, infinite mass and radius).
                for (wi, wall) in walls.iter().enumerate() {
                    let slot = k * nwp + wi;
                    let hst = &mut wh[slot];
                    let mut dummy = Spring::default();
                    let sp = if M::FRICTION {
                        &mut ws[slot]
                    } else {
                        &mut dummy
                    };
                    match wall_contact::<D, M>(
                        &law,
                        wall,
                        lengths.get(wall.axis),
                        radius[i],
                        pos[i],
                        v[k],
                        w[k],
                        inv_mass[i],
                        hst,
                        sp,
                    ) {
                        WallContact::Apart => {}
                        WallContact::Opened(d) => p.sums.add_opened(&d),
                        WallContact::Touching { outcome: o, torque } => {
                            fi += o.force;
                            if M::FRICTION {
                                ti += torque;
                            }
                            p.sums.add_contact(
                                &o.dissipation,
                                o.normal_energy,
                                o.tangential_energy,
                            );
                        }
                    }
                }
                if GRAVITY {
                    fi += g * mass[i];
                }
                f[k] = fi;
                if M::FRICTION {
                    t[k] = ti;
                }
                if kick {
                    integrate::kick(&mut v[k], fi, inv_mass[i], h);
                    if M::FRICTION {
                        integrate::kick(&mut w[k], ti, inv_inertia[i], h);
                    }
                }
                p.kinetic += 0.5 * mass[i] * v[k].norm2();
                if M::FRICTION {
                    p.rotational += 0.5 / inv_inertia[i] * w[k].norm2();
                }
            }
            p.bad = !(p.kinetic.is_finite()
                && p.rotational.is_finite()
                && p.sums.diss.total().is_finite());
            *part = p;
        };
        let team = &self.team;
        let shares = team
            .split_at(partials, |g| g.div_ceil(CHUNK))
            .zip(team.split(force, 1))
            .zip(team.split(torque, 1))
            .zip(team.split(vel, 1))
            .zip(team.split(omega, 1))
            .zip(team.split(wall_hist, nwp))
            .zip(team.split(wall_spring, nwp))
            .into_shares();
        let bounds = team.bounds();
        team.run(|t| {
            let Some(((((((partials, force), torque), vel), omega), wall_hist), wall_spring)) =
                shares.take(t)
            else {
                return;
            };
            let c0 = bounds[t] / CHUNK;
            partials
                .iter_mut()
                .zip(force.chunks_mut(CHUNK))
                .zip(torque.chunks_mut(CHUNK))
                .zip(vel.chunks_mut(CHUNK))
                .zip(omega.chunks_mut(CHUNK))
                .zip(wall_hist.chunks_mut(CHUNK * nwp))
                .zip(wall_spring.chunks_mut(CHUNK * nwp))
                .enumerate()
                .for_each(|(c, slices)| body((c0 + c, slices)));
        });
        let mut tot = Partial::<D>::default();
        for p in &self.partials {
            tot.sums.add(&p.sums);
            tot.kinetic += p.kinetic;
            tot.rotational += p.rotational;
            tot.bottom_force += p.bottom_force;
            tot.top_force += p.top_force;
            tot.bad |= p.bad;
        }
        self.last = tot;
        if tot.bad || !tot.sums.normal_energy.is_finite() {
            return Err(self.diagnose());
        }
        Ok(())
    }

    /// Number of the grain–grain contacts [`System::for_each_contact`]
    /// visits (flat-wall contacts are not included; [`System::contact_count`]
    /// includes them).
    pub fn pair_contact_count(&self) -> u64 {
        (0..self.hist.len())
            .filter(|&k| self.reported(k).is_some())
            .count() as u64
    }

    /// Whether pair `k` is a reported contact, and its dissipation over the
    /// last step: positive overlap, or (while recording) a non-zero
    /// dissipation in the step. The one rule of [`System::pair_contact_count`]
    /// and [`System::for_each_contact`], which must agree.
    #[inline]
    fn reported(&self, k: usize) -> Option<Dissipation> {
        let diss = if self.record {
            self.pair_diss.get(k).copied().unwrap_or_default()
        } else {
            Dissipation::default()
        };
        (self.hist[k].overlap > 0.0 || diss.total() != 0.0).then_some(diss)
    }

    /// Visits every contact with positive overlap and, while recording, every
    /// contact that opened during the last step with a non-zero dissipation
    /// in it (overlap ≤ 0, zero force; without them the contacts' dissipation
    /// would not add up to the step's): `(i, j, force on i, ℓ_i, ℓ_j, overlap,
    /// dissipation over the last step (if recording), sliding)`, storage indices.
    pub fn for_each_contact(&self, mut f: impl FnMut(ContactView<D>)) {
        for i in 0..self.len() {
            for k in self.nl.start[i] as usize..self.nl.start[i + 1] as usize {
                let Some(diss) = self.reported(k) else {
                    continue;
                };
                let h = &self.hist[k];
                let e = self.nl.entries[k];
                let j = e.j as usize;
                let dx = self.pos[i] - self.pos[j] + self.shifts[e.image as usize];
                let n = dx * (1.0 / dx.norm());
                f(ContactView {
                    i,
                    j,
                    force: self.pair_force[k],
                    branch_i: n * (-(self.radius[i] - 0.5 * h.overlap)),
                    branch_j: n * (self.radius[j] - 0.5 * h.overlap),
                    overlap: h.overlap,
                    dissipation: diss,
                    sliding: h.sliding,
                });
            }
        }
    }

    /// The free grains' mean diameter.
    fn mean_diameter(&self) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (r, k) in self.radius.iter().zip(&self.kind) {
            if *k == Kind::Free {
                sum += 2.0 * r;
                n += 1;
            }
        }
        sum / n.max(1) as f64
    }

    /// Scales axis `axis` of the box and every position along it by `factor`
    /// (affine compression; used by the packing preparation), then rebuilds
    /// the neighbour list. Contact histories are kept.
    ///
    /// # Errors
    /// The rebuilt list is over the pair budget.
    pub fn scale_axis(&mut self, axis: usize, factor: f64) -> Result<(), StepError> {
        for i in 0..self.len() {
            let x = self.pos[i].get(axis)
                + self.image_count[i][axis] as f64 * self.box_lengths.get(axis);
            self.pos[i].set(axis, x * factor);
            self.image_count[i][axis] = 0;
        }
        let l = self.box_lengths.get(axis) * factor;
        self.box_lengths.set(axis, l);
        self.shifts = shift_table::<D>(self.box_lengths);
        self.rebuild()
    }

    /// Total momentum of the free grains.
    pub fn momentum(&self) -> D::Vector {
        let mut p = D::Vector::default();
        for i in 0..self.len() {
            if self.kind[i] == Kind::Free {
                p += self.vel[i] * self.mass[i];
            }
        }
        p
    }
}

/// One contact, as seen by [`System::for_each_contact`].
#[derive(Clone, Copy, Debug)]
pub struct ContactView<D: Dim> {
    /// Storage index of the first grain.
    pub i: usize,
    /// Storage index of the second grain.
    pub j: usize,
    /// Force on the first grain.
    pub force: D::Vector,
    /// Branch vector of the first grain (centre to contact point).
    pub branch_i: D::Vector,
    /// Branch vector of the second grain.
    pub branch_j: D::Vector,
    /// Overlap.
    pub overlap: f64,
    /// Dissipation over the last step (zero unless recording).
    pub dissipation: Dissipation,
    /// Sliding flag.
    pub sliding: bool,
}
