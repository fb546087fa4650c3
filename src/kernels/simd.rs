//! A small vector abstraction so each kernel is written once.
//!
//! Kernels are generic over [`Simd`] and marked `#[inline(always)]`; a thin
//! `#[target_feature]` entry point per ISA instantiates them, so the generic
//! body is compiled with that ISA's instructions. A token type ([`Avx2`],
//! [`Avx512`]) can only be made after the CPU was checked, which is what makes
//! its methods sound to call.
//!
//! [`Scalar`] is the same code at one lane: it builds for any target and is the
//! fallback path (the *reference* kernels in `reference.rs` are separate,
//! naive, and free of `unsafe`).

/// Vector operations on `LANES` f32 values.
///
/// Kernels load and store through [`load_slice`](Simd::load_slice) and
/// [`store_slice`](Simd::store_slice), which check the slice's length; the
/// pointer loads and stores under them are `unsafe` (the caller guarantees
/// `LANES` readable or writable f32 at the pointer). Everything else is safe.
pub trait Simd: Copy + Send + Sync + 'static {
    /// f32 lanes per vector.
    const LANES: usize;
    /// The vector register type.
    type V: Copy;

    /// All lanes set to `x`.
    fn splat(self, x: f32) -> Self::V;
    /// Unaligned load of `LANES` values.
    ///
    /// # Safety
    /// `p` must point to `LANES` readable f32.
    unsafe fn load(self, p: *const f32) -> Self::V;
    /// Unaligned store of `LANES` values.
    ///
    /// # Safety
    /// `p` must point to `LANES` writable f32.
    unsafe fn store(self, p: *mut f32, v: Self::V);
    /// Loads the first `LANES` values of `src`. The length is checked here,
    /// once for every kernel; a slice taken outside a loop with a known
    /// length lets the compiler drop the check.
    ///
    /// # Panics
    /// If `src` holds fewer than `LANES` values (a kernel bug).
    #[inline(always)]
    fn load_slice(self, src: &[f32]) -> Self::V {
        let src = &src[..Self::LANES];
        // SAFETY: `src` holds exactly `LANES` readable f32.
        unsafe { self.load(src.as_ptr()) }
    }
    /// Stores `v` into the first `LANES` values of `dst`.
    ///
    /// # Panics
    /// If `dst` holds fewer than `LANES` values (a kernel bug).
    #[inline(always)]
    fn store_slice(self, dst: &mut [f32], v: Self::V) {
        let dst = &mut dst[..Self::LANES];
        // SAFETY: `dst` holds exactly `LANES` writable f32.
        unsafe { self.store(dst.as_mut_ptr(), v) }
    }
    /// `a + b`.
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a - b`.
    fn sub(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a * b`.
    fn mul(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a / b`.
    fn div(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a * b + c`, fused where the ISA has it.
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// Lane-wise maximum (`b` where either is NaN, as `maxps` does).
    fn max(self, a: Self::V, b: Self::V) -> Self::V;
    /// Lane-wise minimum (`b` where either is NaN, as `minps` does).
    fn min(self, a: Self::V, b: Self::V) -> Self::V;
    /// Round to the nearest integer, ties to even.
    fn round(self, a: Self::V) -> Self::V;
    /// `2^n` for lanes of `n` that hold integers in `[-126, 127]`.
    fn pow2i(self, n: Self::V) -> Self::V;
    /// Lane-wise absolute value.
    fn abs(self, a: Self::V) -> Self::V;
    /// Copies the sign bit of `sign` onto `mag` (which must be non-negative).
    fn with_sign_of(self, mag: Self::V, sign: Self::V) -> Self::V;
    /// Per lane: `if c < t { a } else { b }`.
    fn select_lt(self, c: Self::V, t: Self::V, a: Self::V, b: Self::V) -> Self::V;
    /// Sum of all lanes.
    fn reduce_add(self, a: Self::V) -> f32;
    /// Maximum of all lanes.
    fn reduce_max(self, a: Self::V) -> f32;
}

/// Portable one-lane path.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scalar;

impl Simd for Scalar {
    const LANES: usize = 1;
    type V = f32;

    #[inline(always)]
    fn splat(self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> f32 {
        // SAFETY: the caller guarantees one readable f32 at `p`.
        unsafe { p.read_unaligned() }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: f32) {
        // SAFETY: the caller guarantees one writable f32 at `p`.
        unsafe { p.write_unaligned(v) }
    }
    #[inline(always)]
    fn add(self, a: f32, b: f32) -> f32 {
        a + b
    }
    #[inline(always)]
    fn sub(self, a: f32, b: f32) -> f32 {
        a - b
    }
    #[inline(always)]
    fn mul(self, a: f32, b: f32) -> f32 {
        a * b
    }
    #[inline(always)]
    fn div(self, a: f32, b: f32) -> f32 {
        a / b
    }
    #[inline(always)]
    fn mul_add(self, a: f32, b: f32, c: f32) -> f32 {
        // Not `f32::mul_add`: without hardware FMA that is a slow libm call.
        a * b + c
    }
    #[inline(always)]
    fn max(self, a: f32, b: f32) -> f32 {
        if a > b { a } else { b }
    }
    #[inline(always)]
    fn min(self, a: f32, b: f32) -> f32 {
        if a < b { a } else { b }
    }
    #[inline(always)]
    fn round(self, a: f32) -> f32 {
        a.round_ties_even()
    }
    #[inline(always)]
    fn pow2i(self, n: f32) -> f32 {
        f32::from_bits(((n as i32 + 127) as u32) << 23)
    }
    #[inline(always)]
    fn abs(self, a: f32) -> f32 {
        a.abs()
    }
    #[inline(always)]
    fn with_sign_of(self, mag: f32, sign: f32) -> f32 {
        f32::from_bits(mag.to_bits() | (sign.to_bits() & 0x8000_0000))
    }
    #[inline(always)]
    fn select_lt(self, c: f32, t: f32, a: f32, b: f32) -> f32 {
        if c < t { a } else { b }
    }
    #[inline(always)]
    fn reduce_add(self, a: f32) -> f32 {
        a
    }
    #[inline(always)]
    fn reduce_max(self, a: f32) -> f32 {
        a
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Simd;
    use core::arch::x86_64::*;

    /// AVX2 + FMA token: 8 lanes. Exists only on CPUs that have both.
    #[derive(Clone, Copy, Debug)]
    pub struct Avx2(());

    impl Avx2 {
        /// The token, if this CPU has AVX2 and FMA.
        pub fn new() -> Option<Self> {
            (is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
                .then_some(Avx2(()))
        }
    }

    /// AVX-512F token: 16 lanes. Exists only on CPUs that have it.
    #[derive(Clone, Copy, Debug)]
    pub struct Avx512(());

    impl Avx512 {
        /// The token, if this CPU has AVX-512F.
        pub fn new() -> Option<Self> {
            is_x86_feature_detected!("avx512f").then_some(Avx512(()))
        }
    }

    // Every `unsafe` block below calls intrinsics of the token's ISA; a token
    // is made only by `new`, after the CPU reported that ISA.
    impl Simd for Avx2 {
        const LANES: usize = 8;
        type V = __m256;

        #[inline(always)]
        fn splat(self, x: f32) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(self, p: *const f32) -> __m256 {
            // SAFETY: the caller guarantees 8 readable f32, and the token proves the ISA.
            unsafe { _mm256_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32, v: __m256) {
            // SAFETY: the caller guarantees 8 writable f32, and the token proves the ISA.
            unsafe { _mm256_storeu_ps(p, v) }
        }
        #[inline(always)]
        fn add(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_add_ps(a, b) }
        }
        #[inline(always)]
        fn sub(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_sub_ps(a, b) }
        }
        #[inline(always)]
        fn mul(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_mul_ps(a, b) }
        }
        #[inline(always)]
        fn div(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_div_ps(a, b) }
        }
        #[inline(always)]
        fn mul_add(self, a: __m256, b: __m256, c: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn max(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_max_ps(a, b) }
        }
        #[inline(always)]
        fn min(self, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_min_ps(a, b) }
        }
        #[inline(always)]
        fn round(self, a: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        fn pow2i(self, n: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe {
                let i = _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127));
                _mm256_castsi256_ps(_mm256_slli_epi32::<23>(i))
            }
        }
        #[inline(always)]
        fn abs(self, a: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_andnot_ps(_mm256_set1_ps(-0.0), a) }
        }
        #[inline(always)]
        fn with_sign_of(self, mag: __m256, sign: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_or_ps(mag, _mm256_and_ps(sign, _mm256_set1_ps(-0.0))) }
        }
        #[inline(always)]
        fn select_lt(self, c: __m256, t: __m256, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm256_blendv_ps(b, a, _mm256_cmp_ps::<_CMP_LT_OQ>(c, t)) }
        }
        #[inline(always)]
        fn reduce_add(self, a: __m256) -> f32 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe {
                let s = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps::<1>(a));
                let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)))
            }
        }
        #[inline(always)]
        fn reduce_max(self, a: __m256) -> f32 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe {
                let s = _mm_max_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps::<1>(a));
                let s = _mm_max_ps(s, _mm_movehl_ps(s, s));
                _mm_cvtss_f32(_mm_max_ss(s, _mm_movehdup_ps(s)))
            }
        }
    }

    impl Simd for Avx512 {
        const LANES: usize = 16;
        type V = __m512;

        #[inline(always)]
        fn splat(self, x: f32) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(self, p: *const f32) -> __m512 {
            // SAFETY: the caller guarantees 16 readable f32, and the token proves the ISA.
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32, v: __m512) {
            // SAFETY: the caller guarantees 16 writable f32, and the token proves the ISA.
            unsafe { _mm512_storeu_ps(p, v) }
        }
        #[inline(always)]
        fn add(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_add_ps(a, b) }
        }
        #[inline(always)]
        fn sub(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_sub_ps(a, b) }
        }
        #[inline(always)]
        fn mul(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_mul_ps(a, b) }
        }
        #[inline(always)]
        fn div(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_div_ps(a, b) }
        }
        #[inline(always)]
        fn mul_add(self, a: __m512, b: __m512, c: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn max(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_max_ps(a, b) }
        }
        #[inline(always)]
        fn min(self, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_min_ps(a, b) }
        }
        #[inline(always)]
        fn round(self, a: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        fn pow2i(self, n: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe {
                let i = _mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127));
                _mm512_castsi512_ps(_mm512_slli_epi32::<23>(i))
            }
        }
        #[inline(always)]
        fn abs(self, a: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_abs_ps(a) }
        }
        #[inline(always)]
        fn with_sign_of(self, mag: __m512, sign: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe {
                let bit = _mm512_and_si512(_mm512_castps_si512(sign), _mm512_set1_epi32(i32::MIN));
                _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(mag), bit))
            }
        }
        #[inline(always)]
        fn select_lt(self, c: __m512, t: __m512, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(c, t), b, a) }
        }
        #[inline(always)]
        fn reduce_add(self, a: __m512) -> f32 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_reduce_add_ps(a) }
        }
        #[inline(always)]
        fn reduce_max(self, a: __m512) -> f32 {
            // SAFETY: the token proves the CPU has this ISA.
            unsafe { _mm512_reduce_max_ps(a) }
        }
    }
}
