//! A system's dynamic state as plain data ([`SystemState`]), for
//! checkpoints: everything a step reads that the setup does not give
//! (positions, velocities, spins, the last step's forces and torques, image
//! counters, the neighbour list with its build positions and contact
//! histories, plate and wall state, the ledger's cumulative terms and the
//! last step's sums). [`System::restore`] puts it back into a system built
//! from the same setup; the next step is then bitwise the step the saved
//! system would have made, on any thread count.

use super::{ContactSums, Partial, System};
use crate::contact::{Dissipation, HertzTsuji, HertzTsujiMindlin, History, Spring};
use crate::ledger::Cumulative;
use crate::math::{Dim, Vect};
use crate::neighbor::{shift_table, Neighbor, NeighborList};
use serde::{Deserialize, Serialize};

/// The dynamic state of a [`System`], vectors flattened (`DIM` components
/// per vector, 1 or 3 per angular vector), in storage order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SystemState {
    /// 2 or 3.
    pub dim: u32,
    /// Steps done.
    pub step: u64,
    /// Simulated time.
    pub time: f64,
    /// Neighbour-list rebuilds done.
    pub rebuilds: u64,
    /// Grain ids in storage order (checked against the setup's).
    pub ids: Vec<u32>,
    /// Radii in storage order (checked against the setup's).
    pub radius: Vec<f64>,
    /// Positions.
    pub pos: Vec<f64>,
    /// Velocities.
    pub vel: Vec<f64>,
    /// Angular velocities.
    pub omega: Vec<f64>,
    /// Forces of the last evaluation.
    pub force: Vec<f64>,
    /// Torques of the last evaluation.
    pub torque: Vec<f64>,
    /// Periodic image counters.
    pub image_count: Vec<[i32; 3]>,
    /// Positions at the last neighbour-list build.
    pub pos_at_build: Vec<f64>,
    /// Neighbour-list row starts.
    pub nl_start: Vec<u32>,
    /// Neighbour-list entries: the other grain.
    pub nl_j: Vec<u32>,
    /// Neighbour-list entries: the image code.
    pub nl_image: Vec<u8>,
    /// Pair histories.
    pub hist: HistoryState,
    /// Pair tangential springs (empty without friction).
    pub spring: SpringState,
    /// Wall histories.
    pub wall_hist: HistoryState,
    /// Wall tangential springs.
    pub wall_spring: SpringState,
    /// Box lengths.
    pub box_lengths: Vec<f64>,
    /// Plates: bottom force, top force (`DIM` each), then top velocity,
    /// target force, top displacement, bottom displacement, initial gap.
    pub plates: Vec<f64>,
    /// Whether the scene has plates.
    pub plates_present: bool,
    /// Cumulative ledger terms: dashpot, slip, stiffness, work bottom,
    /// work top.
    pub cumulative: [f64; 5],
    /// The last step's sums: dashpot, slip, stiffness, normal energy,
    /// tangential energy, kinetic, rotational, bottom force, top force
    /// (`DIM` each).
    pub last: Vec<f64>,
    /// The last step's contact count.
    pub last_contacts: u64,
}

/// Contact histories, flattened.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HistoryState {
    /// Damping vectors (`DIM` per contact).
    pub damping: Vec<f64>,
    /// Overlaps.
    pub overlap: Vec<f64>,
    /// Sliding flags.
    pub sliding: Vec<bool>,
}

/// Tangential springs, flattened.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SpringState {
    /// Spring forces (`DIM` per contact).
    pub force: Vec<f64>,
    /// Inverse radii.
    pub inv_radius: Vec<f64>,
}

fn flat<V: Vect>(v: impl ExactSizeIterator<Item = V>) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len() * V::LEN);
    for x in v {
        for k in 0..V::LEN {
            out.push(x.get(k));
        }
    }
    out
}

/// `n` vectors from `xs`; `what` names the array in errors.
fn unflat<V: Vect>(xs: &[f64], n: usize, what: &str) -> Result<Vec<V>, String> {
    if xs.len() != n * V::LEN {
        return Err(format!(
            "{what}: {} numbers for {n} vectors of {} components",
            xs.len(),
            V::LEN
        ));
    }
    Ok(xs.chunks_exact(V::LEN).map(V::from_slice).collect())
}

impl HistoryState {
    fn of<V: Vect>(h: &[History<V>]) -> Self {
        HistoryState {
            damping: flat(h.iter().map(|h| h.damping)),
            overlap: h.iter().map(|h| h.overlap).collect(),
            sliding: h.iter().map(|h| h.sliding).collect(),
        }
    }

    fn histories<V: Vect>(&self, n: usize, what: &str) -> Result<Vec<History<V>>, String> {
        let damping = unflat::<V>(&self.damping, n, what)?;
        if self.overlap.len() != n || self.sliding.len() != n {
            return Err(format!("{what}: not {n} overlaps and sliding flags"));
        }
        Ok((0..n)
            .map(|k| History {
                damping: damping[k],
                overlap: self.overlap[k],
                sliding: self.sliding[k],
            })
            .collect())
    }
}

impl SpringState {
    fn of<V: Vect>(s: &[Spring<V>]) -> Self {
        SpringState {
            force: flat(s.iter().map(|s| s.force)),
            inv_radius: s.iter().map(|s| s.inv_radius).collect(),
        }
    }

    fn springs<V: Vect>(&self, n: usize, what: &str) -> Result<Vec<Spring<V>>, String> {
        let force = unflat::<V>(&self.force, n, what)?;
        if self.inv_radius.len() != n {
            return Err(format!("{what}: not {n} inverse radii"));
        }
        Ok((0..n)
            .map(|k| Spring {
                force: force[k],
                inv_radius: self.inv_radius[k],
            })
            .collect())
    }
}

impl<D: Dim> System<D> {
    /// The dynamic state, for a checkpoint.
    pub fn snapshot(&self) -> SystemState {
        let p = &self.plates;
        let mut plates = p.bottom_force.to_vec();
        plates.extend(p.top_force.to_vec());
        plates.extend([
            p.top_velocity,
            p.target_force,
            p.top_displacement,
            p.bottom_displacement,
            p.initial_gap,
        ]);
        let c = &self.cumulative;
        let l = &self.last;
        let mut last = vec![
            l.sums.diss.dashpot,
            l.sums.diss.slip,
            l.sums.diss.stiffness,
            l.sums.normal_energy,
            l.sums.tangential_energy,
            l.kinetic,
            l.rotational,
        ];
        last.extend(l.bottom_force.to_vec());
        last.extend(l.top_force.to_vec());
        SystemState {
            dim: D::DIM as u32,
            step: self.step,
            time: self.time,
            rebuilds: self.rebuilds,
            ids: self.id.clone(),
            radius: self.radius.clone(),
            pos: flat(self.pos.iter().copied()),
            vel: flat(self.vel.iter().copied()),
            omega: flat(self.omega.iter().copied()),
            force: flat(self.force.iter().copied()),
            torque: flat(self.torque.iter().copied()),
            image_count: self.image_count.clone(),
            pos_at_build: flat(self.pos_at_build.iter().copied()),
            nl_start: self.nl.start.clone(),
            nl_j: self.nl.entries.iter().map(|e| e.j).collect(),
            nl_image: self.nl.entries.iter().map(|e| e.image).collect(),
            hist: HistoryState::of(&self.hist),
            spring: SpringState::of(&self.spring),
            wall_hist: HistoryState::of(&self.wall_hist),
            wall_spring: SpringState::of(&self.wall_spring),
            box_lengths: self.box_lengths.to_vec(),
            plates,
            plates_present: p.present,
            cumulative: [c.dashpot, c.slip, c.stiffness, c.work_bottom, c.work_top],
            last,
            last_contacts: l.sums.contacts,
        }
    }

    /// Puts a [`SystemState`] back into this system, built from the setup
    /// the state was saved from: the next [`System::step`] is then the step
    /// the saved system would have made.
    ///
    /// # Errors
    /// The state does not belong to this system (dimension, grain ids or
    /// radii differ) or its arrays are inconsistent; the system is then
    /// left as it was.
    pub fn restore(&mut self, st: &SystemState) -> Result<(), String> {
        let n = self.len();
        if st.dim as usize != D::DIM {
            return Err(format!("a {}D state for a {}D scene", st.dim, D::DIM));
        }
        if st.ids != self.id {
            return Err(format!(
                "the grains differ: {} saved against {} of the scene, or in another order",
                st.ids.len(),
                n
            ));
        }
        if st.radius.len() != n
            || st
                .radius
                .iter()
                .zip(&self.radius)
                .any(|(a, b)| a.to_bits() != b.to_bits())
        {
            return Err("the grains' diameters differ from the scene's".into());
        }
        if st.image_count.len() != n {
            return Err(format!(
                "{} image counters for {n} grains",
                st.image_count.len()
            ));
        }
        let pos = unflat::<D::Vector>(&st.pos, n, "positions")?;
        let vel = unflat::<D::Vector>(&st.vel, n, "velocities")?;
        let omega = unflat::<D::AngVector>(&st.omega, n, "angular velocities")?;
        let force = unflat::<D::Vector>(&st.force, n, "forces")?;
        let torque = unflat::<D::AngVector>(&st.torque, n, "torques")?;
        let pos_at_build = unflat::<D::Vector>(&st.pos_at_build, n, "build positions")?;
        if st.nl_j.len() != st.nl_image.len() {
            return Err("neighbour list: entries and image codes differ in number".into());
        }
        let entries: Vec<Neighbor> = st
            .nl_j
            .iter()
            .zip(&st.nl_image)
            .map(|(&j, &image)| Neighbor { j, image })
            .collect();
        let m = entries.len();
        let nl = NeighborList::from_rows(n, st.nl_start.clone(), entries)?;
        let hist = st.hist.histories::<D::Vector>(m, "contact histories")?;
        let spring = st
            .spring
            .springs::<D::Vector>(if self.friction { m } else { 0 }, "tangential springs")?;
        let nw = self.wall_hist.len();
        let wall_hist = st.wall_hist.histories::<D::Vector>(nw, "wall histories")?;
        let wall_spring = st.wall_spring.springs::<D::Vector>(nw, "wall springs")?;
        let box_lengths = unflat::<D::Vector>(&st.box_lengths, 1, "box lengths")?[0];
        let dl = D::DIM;
        if st.plates.len() != 2 * dl + 5 || st.last.len() != 7 + 2 * dl {
            return Err("plate state or last-step sums of the wrong length".into());
        }
        if st.plates_present != self.plates.present {
            return Err("plates in the state but not in the scene, or the reverse".into());
        }
        if [&st.pos, &st.vel, &st.omega, &st.force, &st.torque]
            .iter()
            .any(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err("a position, velocity or force is not finite".into());
        }
        // Everything checked: overwrite.
        self.step = st.step;
        self.time = st.time;
        self.rebuilds = st.rebuilds;
        self.pos = pos;
        self.vel = vel;
        self.omega = omega;
        self.force = force;
        self.torque = torque;
        self.image_count = st.image_count.clone();
        self.pos_at_build = pos_at_build;
        self.nl = nl;
        self.balance_team();
        self.hist = hist;
        self.spring = spring;
        self.wall_hist = wall_hist;
        self.wall_spring = wall_spring;
        self.box_lengths = box_lengths;
        self.shifts = shift_table::<D>(box_lengths);
        let pl = &st.plates;
        self.plates.bottom_force = D::Vector::from_slice(&pl[..dl]);
        self.plates.top_force = D::Vector::from_slice(&pl[dl..2 * dl]);
        self.plates.top_velocity = pl[2 * dl];
        self.plates.target_force = pl[2 * dl + 1];
        self.plates.top_displacement = pl[2 * dl + 2];
        self.plates.bottom_displacement = pl[2 * dl + 3];
        self.plates.initial_gap = pl[2 * dl + 4];
        let c = st.cumulative;
        self.cumulative = Cumulative {
            dashpot: c[0],
            slip: c[1],
            stiffness: c[2],
            work_bottom: c[3],
            work_top: c[4],
        };
        let l = &st.last;
        self.last = Partial {
            sums: ContactSums {
                diss: Dissipation {
                    dashpot: l[0],
                    slip: l[1],
                    stiffness: l[2],
                },
                normal_energy: l[3],
                tangential_energy: l[4],
                contacts: st.last_contacts,
            },
            kinetic: l[5],
            rotational: l[6],
            bottom_force: D::Vector::from_slice(&l[7..7 + dl]),
            top_force: D::Vector::from_slice(&l[7 + dl..7 + 2 * dl]),
            bad: false,
        };
        // The per-pair arrays the list sizes (scratch, or constants of the
        // radii), as a rebuild leaves them.
        match self.friction {
            true => self.fill_pair_constants::<HertzTsujiMindlin>(),
            false => self.fill_pair_constants::<HertzTsuji>(),
        }
        self.pair_force.clear();
        self.pair_force.resize(m, D::Vector::default());
        self.pair_torque.clear();
        if self.friction {
            self.pair_torque.resize(m, D::AngVector::default());
        }
        self.pair_diss.clear();
        if self.record {
            self.pair_diss.resize(m, Dissipation::default());
        }
        self.old_nl = NeighborList::default();
        self.old_hist.clear();
        self.old_spring.clear();
        self.keep.clear();
        Ok(())
    }
}
