//! Lanes: the same scalar operation on [`LANES`] contacts at once, for the
//! batched contact kernel ([`crate::contact::batch`]).
//!
//! [`F`] holds one `f64` per lane and [`Mask`] one condition per lane; every
//! operation is the scalar IEEE operation applied lane by lane, written as a
//! loop over the lanes that the compiler turns into vector instructions
//! (SSE2 by default, AVX2 or AVX-512 where the pair pass dispatches to them at
//! run time). No operation is fused or reordered: a lane computes bit for bit
//! what the scalar code computes for the same contact, so the batched kernel
//! and the scalar kernel agree exactly (the tests of `contact::batch` check
//! it). A conditional of the scalar code becomes a [`F::select`] of both
//! results.
//!
//! [`LaneVect`] lifts the dimension's `Vector` and `AngVector` to lanes:
//! [`LV`]`<N>` is `N` components of [`F`], with the same fixed order of
//! operations as [`Vect::dot`].

use super::Vect;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Contacts per batch: one AVX-512 register of `f64`, two of AVX2.
pub const LANES: usize = 8;

/// One `f64` per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct F(pub [f64; LANES]);

/// One condition per lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mask(pub [bool; LANES]);

macro_rules! lanewise {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F {
            type Output = F;
            #[inline(always)]
            fn $f(self, o: F) -> F {
                let mut r = [0.0; LANES];
                for l in 0..LANES {
                    r[l] = self.0[l] $op o.0[l];
                }
                F(r)
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);
lanewise!(Div, div, /);

impl Neg for F {
    type Output = F;
    #[inline(always)]
    fn neg(self) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = -self.0[l];
        }
        F(r)
    }
}

macro_rules! compare {
    ($f:ident, $op:tt) => {
        /// Lane-wise comparison.
        #[inline(always)]
        pub fn $f(self, o: F) -> Mask {
            let mut r = [false; LANES];
            for l in 0..LANES {
                r[l] = self.0[l] $op o.0[l];
            }
            Mask(r)
        }
    };
}

impl F {
    /// Every lane `x`.
    #[inline(always)]
    pub fn splat(x: f64) -> F {
        F([x; LANES])
    }
    /// Lane-wise `f64::sqrt`.
    #[inline(always)]
    pub fn sqrt(self) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = self.0[l].sqrt();
        }
        F(r)
    }
    /// Lane-wise `f64::max`.
    #[inline(always)]
    pub fn max(self, o: F) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = self.0[l].max(o.0[l]);
        }
        F(r)
    }
    /// `a` where `m`, else `b` (the scalar `if m { a } else { b }`).
    #[inline(always)]
    pub fn select(m: Mask, a: F, b: F) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = if m.0[l] { a.0[l] } else { b.0[l] };
        }
        F(r)
    }
    compare!(lt, <);
    compare!(le, <=);
    compare!(gt, >);
}

impl std::ops::Not for Mask {
    type Output = Mask;
    /// Lane-wise `!`.
    #[inline(always)]
    fn not(self) -> Mask {
        let mut r = [false; LANES];
        for l in 0..LANES {
            r[l] = !self.0[l];
        }
        Mask(r)
    }
}

impl Mask {
    /// Lane-wise `&&` (both sides evaluated).
    #[inline(always)]
    pub fn and(self, o: Mask) -> Mask {
        let mut r = [false; LANES];
        for l in 0..LANES {
            r[l] = self.0[l] & o.0[l];
        }
        Mask(r)
    }
}

/// A vector of the dimension (or an angular vector) in lanes.
pub trait LaneVect:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<F, Output = Self> + Neg<Output = Self>
{
    /// The scalar vector one lane holds.
    type Scalar: Vect;
    /// Every lane zero.
    fn zero() -> Self;
    /// Scalar product, in the order of [`Vect::dot`].
    fn dot(self, o: Self) -> F;
    /// Squared norm.
    #[inline(always)]
    fn norm2(self) -> F {
        self.dot(self)
    }
    /// `a` where `m`, else `b`, component by component.
    fn select(m: Mask, a: Self, b: Self) -> Self;
    /// Lane `l`.
    fn lane(&self, l: usize) -> Self::Scalar;
    /// Sets lane `l`.
    fn set_lane(&mut self, l: usize, v: Self::Scalar);
}

/// `N` components of lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LV<const N: usize>(pub [F; N]);

impl<const N: usize> Add for LV<N> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        LV(std::array::from_fn(|k| self.0[k] + o.0[k]))
    }
}

impl<const N: usize> Sub for LV<N> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        LV(std::array::from_fn(|k| self.0[k] - o.0[k]))
    }
}

impl<const N: usize> Mul<F> for LV<N> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, s: F) -> Self {
        LV(std::array::from_fn(|k| self.0[k] * s))
    }
}

impl<const N: usize> Neg for LV<N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        LV(std::array::from_fn(|k| -self.0[k]))
    }
}

macro_rules! lane_vect {
    ($n:literal, $scalar:ty) => {
        impl LaneVect for LV<$n> {
            type Scalar = $scalar;
            #[inline(always)]
            fn zero() -> Self {
                LV([F::splat(0.0); $n])
            }
            #[inline(always)]
            fn dot(self, o: Self) -> F {
                // As `Vect::dot`: a scalar's is the product alone, a
                // vector's starts from 0.0.
                if $n == 1 {
                    return self.0[0] * o.0[0];
                }
                let mut s = F::splat(0.0);
                for k in 0..$n {
                    s = s + self.0[k] * o.0[k];
                }
                s
            }
            #[inline(always)]
            fn select(m: Mask, a: Self, b: Self) -> Self {
                LV(std::array::from_fn(|k| F::select(m, a.0[k], b.0[k])))
            }
            #[inline(always)]
            fn lane(&self, l: usize) -> $scalar {
                let mut v = <$scalar>::default();
                for k in 0..$n {
                    v.set(k, self.0[k].0[l]);
                }
                v
            }
            #[inline(always)]
            fn set_lane(&mut self, l: usize, v: $scalar) {
                for k in 0..$n {
                    self.0[k].0[l] = v.get(k);
                }
            }
        }
    };
}
lane_vect!(1, f64);
lane_vect!(2, super::V2);
lane_vect!(3, super::V3);

/// 3D cross product in lanes, in the order of [`super::cross`].
#[inline(always)]
pub fn cross(a: LV<3>, b: LV<3>) -> LV<3> {
    let ([ax, ay, az], [bx, by, bz]) = (a.0, b.0);
    LV([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::V3;

    #[test]
    fn a_dot_product_in_lanes_is_the_scalar_one_bit_for_bit() {
        let mut a = LV::<3>::zero();
        let mut b = LV::<3>::zero();
        for l in 0..LANES {
            let x = 0.1 + l as f64;
            a.set_lane(l, V3::new(x, 1.0 / 3.0, -x * 1e-7));
            b.set_lane(l, V3::new(1.0 / x, 1e8, 7.0 / 11.0));
        }
        let d = a.dot(b);
        let c = cross(a, b);
        for l in 0..LANES {
            assert_eq!(d.0[l].to_bits(), a.lane(l).dot(b.lane(l)).to_bits());
            assert_eq!(c.lane(l), crate::math::cross(a.lane(l), b.lane(l)));
        }
    }
}
