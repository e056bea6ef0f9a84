//! The physics-level description of a run: grains, box, walls, plates, drive.
//!
//! This is what the input layer ([`crate::scene`]) produces and what
//! [`crate::system::System`] consumes; it never sees files or TOML.
//!
//! Conventions: the box spans `[0, L_k)` on every axis; x (and z in 3D) are
//! normally periodic, y is bounded. Gravity is `g (sin ψ, −cos ψ, 0)`.

use crate::material::Material;
use crate::math::{Dim, Vect};
use thiserror::Error;

/// What a grain belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u8)]
pub enum Kind {
    /// A free grain, integrated in time.
    Free = 0,
    /// A frozen grain of the bottom plate (moves at `(−U, 0, 0)`).
    BottomPlate = 1,
    /// A frozen grain of the top plate (servo-controlled in y).
    TopPlate = 2,
}

/// Initial state of one grain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrainInit<D: Dim> {
    /// Stable identifier (published in frames; keys contact histories).
    pub id: u32,
    /// Free or plate grain.
    pub kind: Kind,
    /// Diameter.
    pub diameter: f64,
    /// Position.
    pub position: D::Vector,
    /// Velocity (ignored for plate grains, which move with their plate).
    pub velocity: D::Vector,
    /// Angular velocity (ignored for plate grains, which do not rotate).
    pub angular_velocity: D::AngVector,
}

/// A flat, static, frictional wall bounding axis `axis` on its `min` or max side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// Axis index (0 = x, 1 = y, 2 = z).
    pub axis: usize,
    /// True for the wall at coordinate 0 (normal `+e_axis`), false for the wall at `L_axis`.
    pub min_side: bool,
}

impl Wall {
    /// Name as in scene files (`"y-min"`).
    pub fn name(&self) -> String {
        format!(
            "{}-{}",
            ["x", "y", "z"][self.axis],
            if self.min_side { "min" } else { "max" }
        )
    }
}

/// Plate drive, servo and gravity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drive<D: Dim> {
    /// Bottom plate speed `U` (the plate moves at `−U` along x).
    pub bottom_velocity: f64,
    /// Imposed pressure `P` on the top plate.
    pub pressure: f64,
    /// Servo damping `γ_sc`.
    pub servo_damping: f64,
    /// Gravity vector `g (sin ψ, −cos ψ, 0)`.
    pub gravity: D::Vector,
}

impl<D: Dim> Default for Drive<D> {
    fn default() -> Self {
        Self {
            bottom_velocity: 0.0,
            pressure: 0.0,
            servo_damping: 10.0,
            gravity: D::Vector::default(),
        }
    }
}

/// Gravity vector of magnitude `g` at angle `ψ` (degrees, counter-clockwise from −y).
pub fn gravity_vector<D: Dim>(g: f64, psi_deg: f64) -> D::Vector {
    let psi = psi_deg.to_radians();
    let mut v = D::Vector::default();
    v.set(0, g * psi.sin());
    v.set(1, -g * psi.cos());
    v
}

/// Everything a run needs.
#[derive(Clone, Debug)]
pub struct Setup<D: Dim> {
    /// Grain material.
    pub material: Material,
    /// Time step.
    pub dt: f64,
    /// Box lengths.
    pub box_lengths: D::Vector,
    /// Periodicity per axis (first `DIM` entries used).
    pub periodic: [bool; 3],
    /// Flat walls.
    pub walls: Vec<Wall>,
    /// Grains: free grains first is not required; any order.
    pub grains: Vec<GrainInit<D>>,
    /// Plates and gravity.
    pub drive: Drive<D>,
    /// Verlet skin as a fraction of the mean diameter (default 0.15).
    pub skin: f64,
}

/// A setup that cannot be simulated.
#[derive(Debug, Error, PartialEq)]
pub enum SetupError {
    /// Non-positive or non-finite diameter.
    #[error("grain {id}: diameter {diameter} must be positive and finite")]
    BadDiameter {
        /// Grain id.
        id: u32,
        /// Its diameter.
        diameter: f64,
    },
    /// Two grains at the same position.
    #[error("grains {a} and {b} are at the same position {position:?}")]
    SamePosition {
        /// First grain id.
        a: u32,
        /// Second grain id.
        b: u32,
        /// The shared position.
        position: Vec<f64>,
    },
    /// A non-finite initial value.
    #[error("grain {id}: {what} is not finite")]
    NotFinite {
        /// Grain id.
        id: u32,
        /// Which field.
        what: &'static str,
    },
    /// Duplicate grain id.
    #[error("grain id {id} appears twice")]
    DuplicateId {
        /// The id.
        id: u32,
    },
    /// A periodic box too small for the minimum image convention.
    #[error("box length {length} along axis {axis} is below twice the neighbour cut-off {cutoff}; the periodic minimum image would be ambiguous")]
    BoxTooSmall {
        /// Axis index.
        axis: usize,
        /// Its length.
        length: f64,
        /// Neighbour cut-off (largest diameter plus skin).
        cutoff: f64,
    },
    /// A wall on a periodic axis.
    #[error("wall {wall} lies on periodic axis {axis}")]
    WallOnPeriodicAxis {
        /// Wall name.
        wall: String,
        /// Axis index.
        axis: usize,
    },
    /// Something else out of range.
    #[error("{what}")]
    Invalid {
        /// Description.
        what: String,
    },
    /// Material out of range.
    #[error(transparent)]
    Material(#[from] crate::material::MaterialError),
}

impl<D: Dim> Setup<D> {
    /// Largest grain diameter.
    pub fn max_diameter(&self) -> f64 {
        self.grains.iter().map(|g| g.diameter).fold(0.0, f64::max)
    }

    /// Mean grain diameter (of free grains; of all grains if none is free).
    pub fn mean_diameter(&self) -> f64 {
        let free: Vec<f64> = self
            .grains
            .iter()
            .filter(|g| g.kind == Kind::Free)
            .map(|g| g.diameter)
            .collect();
        let all: Vec<f64>;
        let v = if free.is_empty() {
            all = self.grains.iter().map(|g| g.diameter).collect();
            &all
        } else {
            &free
        };
        if v.is_empty() {
            1.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    }

    /// Checks everything that must hold before a run.
    pub fn validate(&self) -> Result<(), SetupError> {
        self.material.validate()?;
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return Err(SetupError::Invalid {
                what: format!("time step dt = {} must be positive", self.dt),
            });
        }
        if !(self.skin > 0.0 && self.skin.is_finite()) {
            return Err(SetupError::Invalid {
                what: format!("skin = {} must be positive", self.skin),
            });
        }
        let mut ids = std::collections::HashSet::new();
        for g in &self.grains {
            if !(g.diameter > 0.0 && g.diameter.is_finite()) {
                return Err(SetupError::BadDiameter {
                    id: g.id,
                    diameter: g.diameter,
                });
            }
            if !g.position.is_finite() {
                return Err(SetupError::NotFinite {
                    id: g.id,
                    what: "position",
                });
            }
            if !g.velocity.is_finite() {
                return Err(SetupError::NotFinite {
                    id: g.id,
                    what: "velocity",
                });
            }
            if !g.angular_velocity.is_finite() {
                return Err(SetupError::NotFinite {
                    id: g.id,
                    what: "angular velocity",
                });
            }
            if !ids.insert(g.id) {
                return Err(SetupError::DuplicateId { id: g.id });
            }
        }
        let cutoff = self.max_diameter() + self.skin * self.mean_diameter();
        for k in 0..D::DIM {
            let l = self.box_lengths.get(k);
            if !(l > 0.0 && l.is_finite()) {
                return Err(SetupError::Invalid {
                    what: format!("box length {l} along axis {k} must be positive"),
                });
            }
            if self.periodic[k] && l < 2.0 * cutoff {
                return Err(SetupError::BoxTooSmall {
                    axis: k,
                    length: l,
                    cutoff,
                });
            }
        }
        for w in &self.walls {
            if w.axis >= D::DIM {
                return Err(SetupError::Invalid {
                    what: format!("wall {} is outside a {}D box", w.name(), D::DIM),
                });
            }
            if self.periodic[w.axis] {
                return Err(SetupError::WallOnPeriodicAxis {
                    wall: w.name(),
                    axis: w.axis,
                });
            }
        }
        // Coincident grains (exact same position, periodic images included).
        let mut keys: Vec<(Vec<u64>, u32)> = self
            .grains
            .iter()
            .map(|g| {
                let key = (0..D::DIM)
                    .map(|k| {
                        let mut x = g.position.get(k);
                        if self.periodic[k] {
                            x = x.rem_euclid(self.box_lengths.get(k));
                        }
                        (x + 0.0).to_bits()
                    })
                    .collect();
                (key, g.id)
            })
            .collect();
        keys.sort();
        for w in keys.windows(2) {
            if w[0].0 == w[1].0 {
                let position = w[0].0.iter().map(|b| f64::from_bits(*b)).collect();
                return Err(SetupError::SamePosition {
                    a: w[0].1,
                    b: w[1].1,
                    position,
                });
            }
        }
        if self.drive.servo_damping <= 0.0 && self.grains.iter().any(|g| g.kind == Kind::TopPlate) {
            return Err(SetupError::Invalid {
                what: "drive.servo-damping must be positive".into(),
            });
        }
        Ok(())
    }
}
