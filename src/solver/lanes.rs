//! A minimal lane abstraction for the per-unit kernels: the same code runs on one `f64` (any
//! CPU) or on four at once with AVX2 (x86-64, chosen at run time).

use std::ops::{Add, Mul, Neg, Sub};

/// Arithmetic on a group of `WIDTH` units.
pub(crate) trait Lane:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Neg<Output = Self>
{
    /// Comparison result.
    type Mask: Copy;
    /// Units per group.
    const WIDTH: usize;
    /// All lanes `v`.
    fn splat(v: f64) -> Self;
    /// Lanes from `s[..WIDTH]`, widened to f64.
    fn load(s: &[f32]) -> Self;
    /// Lane-wise division.
    fn div(self, o: Self) -> Self;
    /// Lane-wise square root.
    fn sqrt(self) -> Self;
    /// Lane-wise maximum.
    fn max(self, o: Self) -> Self;
    /// self > o, false for NaN.
    fn gt(self, o: Self) -> Self::Mask;
    /// self < o, false for NaN.
    fn lt(self, o: Self) -> Self::Mask;
    /// Both masks.
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// `a` where the mask is set, else `b`.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Sum of the lanes.
    fn sum(self) -> f64;
}

impl Lane for f64 {
    type Mask = bool;
    const WIDTH: usize = 1;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn load(s: &[f32]) -> Self {
        f64::from(s[0])
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self / o
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn and(a: bool, b: bool) -> bool {
        a && b
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    fn sum(self) -> f64 {
        self
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use avx::F64x4;

#[cfg(target_arch = "x86_64")]
mod avx {
    //! Four f64 lanes in one AVX register. A value of this type exists only inside functions
    //! compiled with `#[target_feature(enable = "avx2")]` and entered after
    //! `is_x86_feature_detected!("avx2")`; every method is inlined into such a function.
    #![allow(unsafe_code)]

    use super::Lane;
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    /// Four lanes.
    #[derive(Clone, Copy)]
    pub(crate) struct F64x4(__m256d);

    impl Add for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            // SAFETY: only used inside AVX2-enabled functions (see the module documentation).
            Self(unsafe { _mm256_add_pd(self.0, o.0) })
        }
    }
    impl Sub for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_sub_pd(self.0, o.0) })
        }
    }
    impl Mul for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_mul_pd(self.0, o.0) })
        }
    }
    impl Neg for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
    }

    impl Lane for F64x4 {
        type Mask = __m256d;
        const WIDTH: usize = 4;
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn load(s: &[f32]) -> Self {
            let s = &s[..4];
            // SAFETY: as above; `s` holds four f32 (checked by the slice above).
            Self(unsafe { _mm256_cvtps_pd(_mm_loadu_ps(s.as_ptr())) })
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_div_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_max_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn gt(self, o: Self) -> __m256d {
            // SAFETY: as above.
            unsafe { _mm256_cmp_pd::<_CMP_GT_OQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn lt(self, o: Self) -> __m256d {
            // SAFETY: as above.
            unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn and(a: __m256d, b: __m256d) -> __m256d {
            // SAFETY: as above.
            unsafe { _mm256_and_pd(a, b) }
        }
        #[inline(always)]
        fn select(m: __m256d, a: Self, b: Self) -> Self {
            // SAFETY: as above.
            Self(unsafe { _mm256_blendv_pd(b.0, a.0, m) })
        }
        #[inline(always)]
        fn sum(self) -> f64 {
            let mut out = [0.0f64; 4];
            // SAFETY: as above; `out` has room for four f64.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) };
            out.iter().sum()
        }
    }
}
