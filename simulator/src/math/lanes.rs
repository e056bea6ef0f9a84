//! Lanes: the same scalar operation on [`LANES`] contacts at once, for the
//! batched contact kernel ([`crate::contact::batch`]).
//!
//! A [`Lane`] holds one `f64` per lane and its [`Lane::Mask`] one condition
//! per lane; every operation is the scalar IEEE operation applied lane by
//! lane. No operation is fused or reordered: a lane computes bit for bit
//! what the scalar code computes for the same contact, so the batched
//! kernel and the scalar kernel agree exactly (the tests of
//! `contact::batch` check it, for every kind of lanes the machine runs). A
//! conditional of the scalar code becomes a [`Lane::select`] of both
//! results.
//!
//! Two kinds of lanes run the same kernel code:
//! - [`F`], eight `f64` in an array, each operation a loop over the lanes
//!   that the compiler turns into vector instructions of the width the
//!   calling function is compiled for (the AVX2 copy of the pair pass);
//! - [`F512`] (x86-64), one AVX-512 register, each operation one
//!   instruction and each mask a mask register: the pair pass's AVX-512
//!   copy. The compiler's own vectorisation of the eight-lane loops mixes
//!   register widths and spills; the explicit form does not.
//!
//! [`LaneVect`] lifts the dimension's `Vector` and `AngVector` to lanes:
//! [`LV`]`<L, N>` is `N` components of lanes `L`, with the same fixed order
//! of operations as [`Vect::dot`].

use super::Vect;
use std::fmt::Debug;
use std::ops::{Add, Div, Mul, Neg, Not, Sub};

/// Contacts per batch: one AVX-512 register of `f64`, two of AVX2.
pub const LANES: usize = 8;

/// Lane `l` of the result is `f(l)`, written out (`std::array::from_fn`
/// is not always inlined, and a lane operation must be).
#[inline(always)]
pub fn map<T>(mut f: impl FnMut(usize) -> T) -> [T; LANES] {
    [f(0), f(1), f(2), f(3), f(4), f(5), f(6), f(7)]
}

/// One condition per lane.
pub trait LaneMask: Copy + Debug + Not<Output = Self> {
    /// No lane set.
    fn none() -> Self;
    /// Lane-wise `&&` (both sides evaluated).
    fn and(self, o: Self) -> Self;
    /// The conditions as an array.
    fn to_array(self) -> [bool; LANES];
}

/// One `f64` per lane, with the scalar IEEE operations lane by lane.
pub trait Lane:
    Copy
    + Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// Its conditions.
    type Mask: LaneMask;
    /// Every lane `x`.
    fn splat(x: f64) -> Self;
    /// Lanes from an array.
    fn from_array(a: [f64; LANES]) -> Self;
    /// The lanes as an array.
    fn to_array(self) -> [f64; LANES];
    /// Lane-wise `f64::sqrt`.
    fn sqrt(self) -> Self;
    /// Lane-wise `f64::max`.
    fn max(self, o: Self) -> Self;
    /// `a` where `m`, else `b` (the scalar `if m { a } else { b }`).
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Lane-wise `<`.
    fn lt(self, o: Self) -> Self::Mask;
    /// Lane-wise `<=`.
    fn le(self, o: Self) -> Self::Mask;
    /// Lane-wise `>`.
    fn gt(self, o: Self) -> Self::Mask;
    /// Lane `l` is `f(l)` (built in registers: stores of single lanes read
    /// back as a whole register would stall on store forwarding).
    #[inline(always)]
    fn from_lanes(f: impl FnMut(usize) -> f64) -> Self {
        Self::from_array(map(f))
    }
    /// Lane `l`.
    #[inline(always)]
    fn lane(self, l: usize) -> f64 {
        self.to_array()[l]
    }
    /// Sets lane `l` to `x`.
    #[inline(always)]
    fn set_lane(&mut self, l: usize, x: f64) {
        let mut a = self.to_array();
        a[l] = x;
        *self = Self::from_array(a);
    }
}

/// Eight `f64` in an array: the portable lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct F(pub [f64; LANES]);

/// The conditions of [`F`].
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
        #[inline(always)]
        fn $f(self, o: F) -> Mask {
            let mut r = [false; LANES];
            for l in 0..LANES {
                r[l] = self.0[l] $op o.0[l];
            }
            Mask(r)
        }
    };
}

impl Lane for F {
    type Mask = Mask;
    #[inline(always)]
    fn splat(x: f64) -> F {
        F([x; LANES])
    }
    #[inline(always)]
    fn from_array(a: [f64; LANES]) -> F {
        F(a)
    }
    #[inline(always)]
    fn to_array(self) -> [f64; LANES] {
        self.0
    }
    #[inline(always)]
    fn sqrt(self) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = self.0[l].sqrt();
        }
        F(r)
    }
    #[inline(always)]
    fn max(self, o: F) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = self.0[l].max(o.0[l]);
        }
        F(r)
    }
    #[inline(always)]
    fn select(m: Mask, a: F, b: F) -> F {
        let mut r = [0.0; LANES];
        for l in 0..LANES {
            r[l] = if m.0[l] { a.0[l] } else { b.0[l] };
        }
        F(r)
    }
    compare!(lt, <);
    compare!(le, <=);
    compare!(gt, >);
    #[inline(always)]
    fn lane(self, l: usize) -> f64 {
        self.0[l]
    }
    #[inline(always)]
    fn set_lane(&mut self, l: usize, x: f64) {
        self.0[l] = x;
    }
}

impl Not for Mask {
    type Output = Mask;
    #[inline(always)]
    fn not(self) -> Mask {
        let mut r = [false; LANES];
        for l in 0..LANES {
            r[l] = !self.0[l];
        }
        Mask(r)
    }
}

impl LaneMask for Mask {
    #[inline(always)]
    fn none() -> Mask {
        Mask([false; LANES])
    }
    #[inline(always)]
    fn and(self, o: Mask) -> Mask {
        let mut r = [false; LANES];
        for l in 0..LANES {
            r[l] = self.0[l] & o.0[l];
        }
        Mask(r)
    }
    #[inline(always)]
    fn to_array(self) -> [bool; LANES] {
        self.0
    }
}

#[cfg(target_arch = "x86_64")]
pub use avx512::{F512, M512};

/// AVX-512 lanes. Their operations are AVX-512F instructions: they run
/// only inside functions compiled with `#[target_feature(enable =
/// "avx512f")]` on a CPU that has it (the pair pass's AVX-512 copy, chosen
/// by [`crate::isa::Isa`], and the tests that check the CPU first).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use super::{Lane, LaneMask, LANES};
    use core::arch::x86_64 as x;
    use std::ops::{Add, Div, Mul, Neg, Not, Sub};

    /// Eight `f64` in one AVX-512 register.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub struct F512(x::__m512d);

    /// The conditions of [`F512`], in a mask register.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    #[repr(transparent)]
    pub struct M512(x::__mmask8);

    impl std::fmt::Debug for F512 {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            self.to_array().fmt(f)
        }
    }

    // SAFETY (every `unsafe` block of this module): the intrinsics need
    // AVX-512F, which every caller has (the module's documentation); the
    // transmutes are between 64 plain bytes, valid in every bit pattern.
    macro_rules! lanewise {
        ($tr:ident, $f:ident, $i:ident) => {
            impl $tr for F512 {
                type Output = F512;
                #[inline(always)]
                fn $f(self, o: F512) -> F512 {
                    unsafe { F512(x::$i(self.0, o.0)) }
                }
            }
        };
    }
    lanewise!(Add, add, _mm512_add_pd);
    lanewise!(Sub, sub, _mm512_sub_pd);
    lanewise!(Mul, mul, _mm512_mul_pd);
    lanewise!(Div, div, _mm512_div_pd);

    impl Neg for F512 {
        type Output = F512;
        /// The sign bit flipped, as the scalar `-x`.
        #[inline(always)]
        fn neg(self) -> F512 {
            unsafe {
                let sign = x::_mm512_set1_epi64(i64::MIN);
                F512(x::_mm512_castsi512_pd(x::_mm512_xor_epi64(
                    x::_mm512_castpd_si512(self.0),
                    sign,
                )))
            }
        }
    }

    macro_rules! compare {
        ($f:ident, $p:ident) => {
            #[inline(always)]
            fn $f(self, o: F512) -> M512 {
                unsafe { M512(x::_mm512_cmp_pd_mask::<{ x::$p }>(self.0, o.0)) }
            }
        };
    }

    impl Lane for F512 {
        type Mask = M512;
        #[inline(always)]
        fn splat(v: f64) -> F512 {
            unsafe { F512(x::_mm512_set1_pd(v)) }
        }
        #[inline(always)]
        fn from_array(a: [f64; LANES]) -> F512 {
            unsafe { F512(std::mem::transmute::<[f64; LANES], x::__m512d>(a)) }
        }
        #[inline(always)]
        fn to_array(self) -> [f64; LANES] {
            unsafe { std::mem::transmute::<x::__m512d, [f64; LANES]>(self.0) }
        }
        #[inline(always)]
        fn sqrt(self) -> F512 {
            unsafe { F512(x::_mm512_sqrt_pd(self.0)) }
        }
        /// As `f64::max`: the other operand where one is NaN. `vmaxpd`
        /// returns its second operand where the two are equal (signed
        /// zeros) or one is NaN, as the scalar lowering does for the
        /// first operand's NaN; the second operand's NaN is selected out.
        #[inline(always)]
        fn max(self, o: F512) -> F512 {
            unsafe {
                let m = x::_mm512_max_pd(self.0, o.0);
                let o_nan = x::_mm512_cmp_pd_mask::<{ x::_CMP_UNORD_Q }>(o.0, o.0);
                F512(x::_mm512_mask_blend_pd(o_nan, m, self.0))
            }
        }
        #[inline(always)]
        fn select(m: M512, a: F512, b: F512) -> F512 {
            unsafe { F512(x::_mm512_mask_blend_pd(m.0, b.0, a.0)) }
        }
        compare!(lt, _CMP_LT_OQ);
        compare!(le, _CMP_LE_OQ);
        compare!(gt, _CMP_GT_OQ);
    }

    impl Not for M512 {
        type Output = M512;
        #[inline(always)]
        fn not(self) -> M512 {
            M512(!self.0)
        }
    }

    impl LaneMask for M512 {
        #[inline(always)]
        fn none() -> M512 {
            M512(0)
        }
        #[inline(always)]
        fn and(self, o: M512) -> M512 {
            M512(self.0 & o.0)
        }
        #[inline(always)]
        fn to_array(self) -> [bool; LANES] {
            super::map(|l| self.0 >> l & 1 == 1)
        }
    }
}

/// A vector of the dimension (or an angular vector) in lanes.
pub trait LaneVect:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<<Self as LaneVect>::L, Output = Self>
    + Neg<Output = Self>
{
    /// Its lanes.
    type L: Lane;
    /// The scalar vector one lane holds.
    type Scalar: Vect;
    /// Every lane zero.
    fn zero() -> Self;
    /// Lane `l` is `f(l)` (built in registers).
    fn from_lanes(f: impl FnMut(usize) -> Self::Scalar) -> Self;
    /// Scalar product, in the order of [`Vect::dot`].
    fn dot(self, o: Self) -> Self::L;
    /// Squared norm.
    #[inline(always)]
    fn norm2(self) -> Self::L {
        self.dot(self)
    }
    /// `a` where `m`, else `b`, component by component.
    fn select(m: <Self::L as Lane>::Mask, a: Self, b: Self) -> Self;
    /// Lane `l`.
    fn lane(&self, l: usize) -> Self::Scalar;
    /// Every lane, as scalars (each component leaves its register once:
    /// cheaper than [`LaneVect::lane`] lane after lane where `l` is not a
    /// constant).
    fn unpack(self) -> [Self::Scalar; LANES];
    /// Sets lane `l`.
    fn set_lane(&mut self, l: usize, v: Self::Scalar);
}

/// `N` components of lanes `L`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LV<L, const N: usize>(pub [L; N]);

impl<L: Lane, const N: usize> Add for LV<L, N> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        let mut r = self;
        for k in 0..N {
            r.0[k] = self.0[k] + o.0[k];
        }
        r
    }
}

impl<L: Lane, const N: usize> Sub for LV<L, N> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        let mut r = self;
        for k in 0..N {
            r.0[k] = self.0[k] - o.0[k];
        }
        r
    }
}

impl<L: Lane, const N: usize> Mul<L> for LV<L, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, s: L) -> Self {
        let mut r = self;
        for k in 0..N {
            r.0[k] = self.0[k] * s;
        }
        r
    }
}

impl<L: Lane, const N: usize> Neg for LV<L, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        let mut r = self;
        for k in 0..N {
            r.0[k] = -self.0[k];
        }
        r
    }
}

macro_rules! lane_vect {
    ($n:literal, $scalar:ty) => {
        impl<L: Lane> LaneVect for LV<L, $n> {
            type L = L;
            type Scalar = $scalar;
            #[inline(always)]
            fn zero() -> Self {
                LV([L::splat(0.0); $n])
            }
            #[inline(always)]
            fn from_lanes(f: impl FnMut(usize) -> $scalar) -> Self {
                let v: [$scalar; LANES] = map(f);
                let mut r = Self::zero();
                for k in 0..$n {
                    r.0[k] = L::from_array(map(|l| v[l].get(k)));
                }
                r
            }
            #[inline(always)]
            fn dot(self, o: Self) -> L {
                // As `Vect::dot`: a scalar's is the product alone, a
                // vector's starts from 0.0.
                if $n == 1 {
                    return self.0[0] * o.0[0];
                }
                let mut s = L::splat(0.0);
                for k in 0..$n {
                    s = s + self.0[k] * o.0[k];
                }
                s
            }
            #[inline(always)]
            fn select(m: L::Mask, a: Self, b: Self) -> Self {
                let mut r = a;
                for k in 0..$n {
                    r.0[k] = L::select(m, a.0[k], b.0[k]);
                }
                r
            }
            #[inline(always)]
            fn lane(&self, l: usize) -> $scalar {
                let mut v = <$scalar>::default();
                for k in 0..$n {
                    v.set(k, self.0[k].lane(l));
                }
                v
            }
            #[inline(always)]
            fn unpack(self) -> [$scalar; LANES] {
                let mut a = [[0.0; LANES]; $n];
                for k in 0..$n {
                    a[k] = self.0[k].to_array();
                }
                map(|l| {
                    let mut v = <$scalar>::default();
                    for k in 0..$n {
                        v.set(k, a[k][l]);
                    }
                    v
                })
            }
            #[inline(always)]
            fn set_lane(&mut self, l: usize, v: $scalar) {
                for k in 0..$n {
                    self.0[k].set_lane(l, v.get(k));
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
pub fn cross<L: Lane>(a: LV<L, 3>, b: LV<L, 3>) -> LV<L, 3> {
    let ([ax, ay, az], [bx, by, bz]) = (a.0, b.0);
    LV([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::V3;

    fn dot_and_cross<L: Lane>() {
        let mut a = LV::<L, 3>::zero();
        let mut b = LV::<L, 3>::zero();
        for l in 0..LANES {
            let x = 0.1 + l as f64;
            a.set_lane(l, V3::new(x, 1.0 / 3.0, -x * 1e-7));
            b.set_lane(l, V3::new(1.0 / x, 1e8, 7.0 / 11.0));
        }
        let d = a.dot(b);
        let c = cross(a, b);
        let (ua, ub, uc) = (a.unpack(), b.unpack(), c.unpack());
        for l in 0..LANES {
            assert_eq!(d.lane(l).to_bits(), a.lane(l).dot(b.lane(l)).to_bits());
            assert_eq!(c.lane(l), crate::math::cross(a.lane(l), b.lane(l)));
            assert_eq!((ua[l], ub[l], uc[l]), (a.lane(l), b.lane(l), c.lane(l)));
        }
    }

    /// Every operation on edge values (signed zeros, infinities, NaN,
    /// subnormals) against the scalar one, bit for bit.
    fn operations<L: Lane>() {
        let v = [
            0.0,
            -0.0,
            1.5,
            -2.25,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            5e-324,
            1e300,
            -7.0 / 3.0,
        ];
        let bits = |x: f64| if x.is_nan() { u64::MAX } else { x.to_bits() };
        type Op = fn(f64, f64) -> f64;
        for s in 0..v.len() {
            let a: [f64; LANES] = map(|l| v[(s + l) % v.len()]);
            let b: [f64; LANES] = map(|l| v[(s + 3 * l + 1) % v.len()]);
            let (fa, fb) = (L::from_array(a), L::from_array(b));
            let m = fa.lt(fb);
            let checks: [(L, Op); 8] = [
                (fa + fb, |x, y| x + y),
                (fa - fb, |x, y| x - y),
                (fa * fb, |x, y| x * y),
                (fa / fb, |x, y| x / y),
                (-fa, |x, _| -x),
                (fa.sqrt(), |x, _| x.sqrt()),
                (fa.max(fb), |x, y| x.max(y)),
                (L::select(m, fa, fb), |x, y| if x < y { x } else { y }),
            ];
            for (k, (r, f)) in checks.iter().enumerate() {
                for l in 0..LANES {
                    let want = f(a[l], b[l]);
                    // Signed zeros of max may differ between scalar
                    // lowerings; NaN payloads are not compared.
                    if k == 6 && want == 0.0 && r.lane(l) == 0.0 {
                        continue;
                    }
                    assert_eq!(bits(r.lane(l)), bits(want), "op {k}, {} {}", a[l], b[l]);
                }
            }
            let (lt, le, gt) = (
                fa.lt(fb).to_array(),
                fa.le(fb).to_array(),
                fa.gt(fb).to_array(),
            );
            let na = (!fa.lt(fb)).and(fa.le(fb)).to_array();
            for l in 0..LANES {
                assert_eq!(lt[l], a[l] < b[l]);
                assert_eq!(le[l], a[l] <= b[l]);
                assert_eq!(gt[l], a[l] > b[l]);
                assert_eq!(
                    na[l],
                    (a[l] >= b[l] || a[l].is_nan() || b[l].is_nan()) & (a[l] <= b[l])
                );
            }
            assert!(L::Mask::none().to_array().iter().all(|&x| !x));
        }
    }

    #[test]
    fn portable_lanes_are_the_scalar_operations_bit_for_bit() {
        dot_and_cross::<F>();
        operations::<F>();
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_lanes_are_the_scalar_operations_bit_for_bit() {
        if !crate::isa::Isa::Avx512.supported() {
            eprintln!("no AVX-512F on this CPU: the AVX-512 lanes are not tested");
            return;
        }
        #[target_feature(enable = "avx512f")]
        fn run() {
            dot_and_cross::<F512>();
            operations::<F512>();
        }
        #[allow(unsafe_code)]
        // SAFETY: the CPU has AVX-512F (checked above).
        unsafe {
            run()
        }
    }
}
