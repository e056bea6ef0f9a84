//! Dimension-generic small vectors: the dimension alias module.
//!
//! [`V2`] and [`V3`] are `nalgebra`'s `Vector2<f64>` and `Vector3<f64>`; as in
//! parry and rapier, a dimension names its `Vector` and `AngVector` types.
//! One physics source serves 3D spheres and 2D disks. The dimension is a type
//! ([`D2`] or [`D3`]) implementing [`Dim`]; its associated `Vector` and
//! `AngVector` types are chosen at compile time, so a 2D run never touches a z
//! component and no inner loop branches on the dimension. In 2D the angular
//! velocity is a scalar (rotation about z only, the LAMMPS 2D convention).
//!
//! Units are the simulation's arbitrary consistent units (simulator/README.md, Units and default material).

pub mod lanes;

use lanes::{Lane, LaneVect, LV};
use std::fmt::Debug;
use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// Operations shared by translational and angular vectors.
pub trait Vect:
    Copy
    + Default
    + Debug
    + PartialEq
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<f64, Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + 'static
{
    /// Number of components.
    const LEN: usize;
    /// Scalar product.
    fn dot(self, o: Self) -> f64;
    /// Squared Euclidean norm.
    #[inline(always)]
    fn norm2(self) -> f64 {
        self.dot(self)
    }
    /// Euclidean norm.
    #[inline(always)]
    fn norm(self) -> f64 {
        self.norm2().sqrt()
    }
    /// Component `k` (0-based).
    fn get(self, k: usize) -> f64;
    /// Sets component `k`.
    fn set(&mut self, k: usize, v: f64);
    /// Builds a vector from the first `LEN` entries of a slice (missing ones are zero).
    fn from_slice(s: &[f64]) -> Self {
        let mut v = Self::default();
        for k in 0..Self::LEN.min(s.len()) {
            v.set(k, s[k]);
        }
        v
    }
    /// Components as a `Vec` of length `LEN`.
    fn to_vec(self) -> Vec<f64> {
        (0..Self::LEN).map(|k| self.get(k)).collect()
    }
    /// Components as a 3-array: a 2D vector gets `z = 0`; a scalar (the 2D
    /// angular velocity, about z) goes to the z slot.
    #[inline]
    fn to_array3(self) -> [f64; 3] {
        let mut a = [0.0; 3];
        if Self::LEN == 1 {
            a[2] = self.get(0);
        } else {
            for k in 0..Self::LEN.min(3) {
                a[k] = self.get(k);
            }
        }
        a
    }
    /// True when every component is finite.
    fn is_finite(self) -> bool {
        (0..Self::LEN).all(|k| self.get(k).is_finite())
    }
}

impl Vect for f64 {
    const LEN: usize = 1;
    #[inline(always)]
    fn dot(self, o: Self) -> f64 {
        self * o
    }
    #[inline(always)]
    fn get(self, _k: usize) -> f64 {
        self
    }
    #[inline(always)]
    fn set(&mut self, _k: usize, v: f64) {
        *self = v;
    }
}

/// Two-component vector (positions, velocities and forces of 2D disks).
pub type V2 = nalgebra::Vector2<f64>;
/// Three-component vector (3D positions, velocities, forces, angular velocities).
pub type V3 = nalgebra::Vector3<f64>;

// The operators (`+`, `-`, `* f64`, unary `-`, `+=`, `-=`) are nalgebra's,
// component by component, so each component is one IEEE operation as before.
// `dot` is written out in the fixed order `0.0 + x·x' + y·y' (+ z·z')`, not
// nalgebra's `dot`, so that sums keep their rounding and final states stay
// bitwise identical to the hand-made vectors this module used to define.
impl Vect for V2 {
    const LEN: usize = 2;
    #[inline(always)]
    fn dot(self, o: Self) -> f64 {
        0.0 + self.x * o.x + self.y * o.y
    }
    #[inline(always)]
    fn get(self, k: usize) -> f64 {
        [self.x, self.y][k]
    }
    #[inline(always)]
    fn set(&mut self, k: usize, v: f64) {
        match k {
            0 => self.x = v,
            1 => self.y = v,
            _ => {}
        }
    }
}

impl Vect for V3 {
    const LEN: usize = 3;
    #[inline(always)]
    fn dot(self, o: Self) -> f64 {
        0.0 + self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn get(self, k: usize) -> f64 {
        [self.x, self.y, self.z][k]
    }
    #[inline(always)]
    fn set(&mut self, k: usize, v: f64) {
        match k {
            0 => self.x = v,
            1 => self.y = v,
            2 => self.z = v,
            _ => {}
        }
    }
}

/// Compile-time spatial dimension.
pub trait Dim: Copy + Clone + Debug + Send + Sync + Default + 'static {
    /// 2 or 3.
    const DIM: usize;
    /// Position, velocity, force.
    type Vector: Vect;
    /// Angular velocity and torque: scalar in 2D, vector in 3D.
    type AngVector: Vect;
    /// Moment of inertia factor: `I = INERTIA_FACTOR · m r²` (2/5 sphere, 1/2 disk).
    const INERTIA_FACTOR: f64;
    /// `Vector` in lanes `L` ([`lanes`]).
    type LaneVector<L: Lane>: LaneVect<L = L, Scalar = Self::Vector>;
    /// `AngVector` in lanes `L`.
    type LaneAng<L: Lane>: LaneVect<L = L, Scalar = Self::AngVector>;
    /// `ω × ℓ`.
    fn ang_cross(w: Self::AngVector, l: Self::Vector) -> Self::Vector;
    /// [`Dim::ang_cross`] in lanes, in the same order of operations.
    fn lane_ang_cross<L: Lane>(w: Self::LaneAng<L>, l: Self::LaneVector<L>) -> Self::LaneVector<L>;
    /// [`Dim::moment`] in lanes, in the same order of operations.
    fn lane_moment<L: Lane>(l: Self::LaneVector<L>, f: Self::LaneVector<L>) -> Self::LaneAng<L>;
    /// Torque `ℓ × F`.
    fn moment(l: Self::Vector, f: Self::Vector) -> Self::AngVector;
    /// Volume (3D) or area (2D) of a grain of radius `r`.
    fn grain_volume(r: f64) -> f64;
    /// Unit vector along axis `k`.
    fn unit(k: usize) -> Self::Vector {
        let mut v = Self::Vector::default();
        v.set(k, 1.0);
        v
    }
}

/// Two dimensions: disks in the x–y plane.
#[derive(Clone, Copy, Debug, Default)]
pub struct D2;
/// Three dimensions: spheres.
#[derive(Clone, Copy, Debug, Default)]
pub struct D3;

impl Dim for D2 {
    const DIM: usize = 2;
    type Vector = V2;
    type AngVector = f64;
    type LaneVector<L: Lane> = LV<L, 2>;
    type LaneAng<L: Lane> = LV<L, 1>;
    const INERTIA_FACTOR: f64 = 0.5;
    #[inline(always)]
    fn ang_cross(w: f64, l: V2) -> V2 {
        V2::new(-w * l.y, w * l.x)
    }
    #[inline(always)]
    fn lane_ang_cross<L: Lane>(w: LV<L, 1>, l: LV<L, 2>) -> LV<L, 2> {
        let w: L = w.0[0];
        LV([-w * l.0[1], w * l.0[0]])
    }
    #[inline(always)]
    fn lane_moment<L: Lane>(l: LV<L, 2>, f: LV<L, 2>) -> LV<L, 1> {
        LV([l.0[0] * f.0[1] - l.0[1] * f.0[0]])
    }
    #[inline(always)]
    fn moment(l: V2, f: V2) -> f64 {
        l.x * f.y - l.y * f.x
    }
    fn grain_volume(r: f64) -> f64 {
        std::f64::consts::PI * r * r
    }
}

impl Dim for D3 {
    const DIM: usize = 3;
    type Vector = V3;
    type AngVector = V3;
    type LaneVector<L: Lane> = LV<L, 3>;
    type LaneAng<L: Lane> = LV<L, 3>;
    const INERTIA_FACTOR: f64 = 0.4;
    #[inline(always)]
    fn ang_cross(w: V3, l: V3) -> V3 {
        cross(w, l)
    }
    #[inline(always)]
    fn lane_ang_cross<L: Lane>(w: LV<L, 3>, l: LV<L, 3>) -> LV<L, 3> {
        lanes::cross(w, l)
    }
    #[inline(always)]
    fn lane_moment<L: Lane>(l: LV<L, 3>, f: LV<L, 3>) -> LV<L, 3> {
        lanes::cross(l, f)
    }
    #[inline(always)]
    fn moment(l: V3, f: V3) -> V3 {
        cross(l, f)
    }
    fn grain_volume(r: f64) -> f64 {
        4.0 / 3.0 * std::f64::consts::PI * r * r * r
    }
}

/// 3D cross product.
#[inline(always)]
pub fn cross(a: V3, b: V3) -> V3 {
    V3::new(
        a.y * b.z - a.z * b.y,
        a.z * b.x - a.x * b.z,
        a.x * b.y - a.y * b.x,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_products_agree_between_dimensions() {
        // ω = ω_z ẑ: ω × ℓ in 3D must equal the 2D formula.
        let l = V3::new(0.3, -0.7, 0.0);
        let w = V3::new(0.0, 0.0, 1.3);
        let c3 = D3::ang_cross(w, l);
        let c2 = D2::ang_cross(1.3, V2::new(0.3, -0.7));
        assert_eq!((c3.x, c3.y, c3.z), (c2.x, c2.y, 0.0));
        let f = V3::new(2.0, 0.5, 0.0);
        assert_eq!(
            D3::moment(l, f).z,
            D2::moment(V2::new(0.3, -0.7), V2::new(2.0, 0.5))
        );
    }

    #[test]
    fn set_and_get_components() {
        let mut v = V3::default();
        v.set(2, 4.0);
        v.set(0, 1.0);
        assert_eq!(v, V3::new(1.0, 0.0, 4.0));
        assert_eq!(v.get(2), 4.0);
        assert_eq!(V2::from_slice(&[1.0, 2.0, 3.0]), V2::new(1.0, 2.0));
    }
}
