//! Vector math: `exp`, `expm1`, `tanh`, `sigmoid`, `relu`, `elu` and a row
//! softmax, written once over [`Simd`].
//!
//! The `*_v` element functions are `#[inline(always)]` so other kernels can
//! apply them to accumulator registers in their epilogues (a conv kernel
//! applies [`tanh_v`] or [`elu_v`] at store time, not in an extra pass). The slice kernels take an
//! [`Isa`] and run the same generic body through the one ISA ladder,
//! `isa::dispatch`, which checks the CPU.
//!
//! NaN in gives NaN out for every function. The [`Simd::min`] and
//! [`Simd::max`] of the x86 paths return their *second* operand when either is
//! NaN, so every clamp below puts the input second; `select_lt` is false for
//! NaN, so every select puts the NaN-carrying value in its `else` arm.

use crate::error::{Error, Result};
use crate::kernels::isa::{Isa, OnIsa, dispatch};
use crate::kernels::simd::Simd;

/// Largest f32 whose exponential is finite: `ln(f32::MAX)` rounded down.
/// Above it `exp` returns `+inf`.
const EXP_HI: f32 = 88.722_83;
/// Smallest f32 whose exponential is a normal float: `ln(f32::MIN_POSITIVE)`
/// rounded up. Below it `exp` returns `0` rather than a subnormal.
const EXP_LO: f32 = -87.336_54;
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// `ln 2` split so that `n * LN2_HI` is exact for the `n` in use (Cephes):
/// `LN2_HI` has 9 significant bits.
const LN2_HI: f32 = 355.0 / 512.0;
const LN2_LO: f32 = -2.121_944_4e-4;
/// Cephes `expf` polynomial for `e^r` on `|r| <= ln2 / 2`:
/// `1 + r + r^2 * P(r)`, coefficients highest degree first.
const EXP_P: [f32; 6] = [
    1.987_569_2e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];
/// Below this `|x|`, `expm1` uses its Taylor series: `exp(x) - 1` would lose
/// up to all bits to cancellation there, while at 0.5 the subtraction costs
/// at most about one ulp.
const EXPM1_SERIES_BELOW: f32 = 0.5;
/// `expm1(x) = x + x^2 * Q(x)` with `Q` the Taylor series `1/2! + x/3! + ...
/// + x^7/9!`, highest degree first. The first dropped term, `x^10/10!`, is
/// below 3e-10 for `|x| < 0.5`, far under half an ulp.
const EXPM1_Q: [f32; 8] = [
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    1.0 / 2.0,
];
/// Below this `|x|`, `tanh` uses the Cephes odd polynomial; above it, the
/// `exp` form, whose cancellation is harmless there.
const TANH_POLY_BELOW: f32 = 0.625;
/// Cephes `tanhf` polynomial: `tanh x = x + x^3 * P(x^2)`, highest degree first.
const TANH_P: [f32; 5] = [
    -5.704_988_7e-3,
    2.063_909e-2,
    -5.373_971_6e-2,
    1.333_144_2e-1,
    -3.333_328e-1,
];

/// Widest vector of any path, in f32 lanes; sizes the tail buffers.
const MAX_LANES: usize = 16;

/// Horner evaluation of `c[0] * x^(n-1) + ... + c[n-1]`.
#[inline(always)]
fn horner<S: Simd>(s: S, x: S::V, c: &[f32]) -> S::V {
    let mut acc = s.splat(c[0]);
    for &ci in &c[1..] {
        acc = s.mul_add(acc, x, s.splat(ci));
    }
    acc
}

/// `e^x` per lane, within about 1 ulp for normal results.
///
/// `x > ln(f32::MAX)` (about 88.7228) gives `+inf`, `x < ln(f32::MIN_POSITIVE)`
/// (about -87.3365) gives `0`, and NaN gives NaN.
#[inline(always)]
pub fn exp_v<S: Simd>(s: S, x: S::V) -> S::V {
    // Clamp first so the exponent `n` stays in `[-126, 128]` in every lane,
    // including those the selects below replace. Input second: NaN survives.
    let xc = s.max(s.splat(EXP_LO), s.min(s.splat(EXP_HI), x));
    let n = s.round(s.mul(xc, s.splat(LOG2E)));
    let r = s.mul_add(n, s.splat(-LN2_HI), xc);
    let r = s.mul_add(n, s.splat(-LN2_LO), r);
    // (r^2 * P(r) + r) + 1, in the Cephes order: the small terms are summed
    // before the single rounding at the scale of 1.
    let p = s.add(
        s.mul_add(s.mul(r, r), horner(s, r, &EXP_P), r),
        s.splat(1.0),
    );
    // Just below EXP_HI, `n` reaches 128, one past what `pow2i` can build:
    // scale by 2^min(n, 127), then double once more where `n` was 128.
    let m = s.min(s.splat(127.0), n);
    let scaled = s.mul(p, s.pow2i(m));
    let y = s.mul_add(scaled, s.sub(n, m), scaled);
    let y = s.select_lt(s.splat(EXP_HI), x, s.splat(f32::INFINITY), y);
    s.select_lt(x, s.splat(EXP_LO), s.splat(0.0), y)
}

/// `e^x - 1` per lane, accurate to a few ulp relative also near 0.
///
/// Large `x` gives `+inf`, very negative `x` gives exactly `-1`, NaN gives NaN.
#[inline(always)]
pub fn expm1_v<S: Simd>(s: S, x: S::V) -> S::V {
    let series = s.mul_add(s.mul(x, x), horner(s, x, &EXPM1_Q), x);
    let direct = s.sub(exp_v(s, x), s.splat(1.0));
    // NaN fails the comparison and takes `direct`, which is NaN.
    s.select_lt(s.abs(x), s.splat(EXPM1_SERIES_BELOW), series, direct)
}

/// `tanh x` per lane; exactly `±1` once `|x|` is large (about 9), NaN gives NaN.
#[inline(always)]
pub fn tanh_v<S: Simd>(s: S, x: S::V) -> S::V {
    // Both branches work on |x| and the sign is put back once, so tanh is
    // odd bit for bit and tanh(-0) = -0.
    let a = s.abs(x);
    let z = s.mul(a, a);
    let small = s.mul_add(horner(s, z, &TANH_P), s.mul(z, a), a);
    let e = exp_v(s, s.add(a, a));
    // 1 - 2 / (e^2a + 1) lies in [0, 1] and is exactly 1 once e is large or inf.
    let one = s.splat(1.0);
    let large = s.sub(one, s.div(s.splat(2.0), s.add(e, one)));
    // NaN fails the comparison and takes `large`, which is NaN.
    let mag = s.select_lt(a, s.splat(TANH_POLY_BELOW), small, large);
    s.with_sign_of(mag, x)
}

/// `1 / (1 + e^-x)` per lane, always in `[0, 1]`: `e^-x` saturates to `+inf`
/// or `0`, never NaN, for large `|x|`. NaN gives NaN.
#[inline(always)]
pub fn sigmoid_v<S: Simd>(s: S, x: S::V) -> S::V {
    let one = s.splat(1.0);
    let e = exp_v(s, s.sub(s.splat(0.0), x));
    s.div(one, s.add(one, e))
}

/// `max(x, 0)` per lane; NaN gives NaN and `-0` stays `-0`.
#[inline(always)]
pub fn relu_v<S: Simd>(s: S, x: S::V) -> S::V {
    // Input second: `max` returns it when it is NaN.
    s.max(s.splat(0.0), x)
}

/// ELU with alpha 1: `x` for `x > 0`, else `expm1(x)`; never below `-1`.
/// NaN gives NaN.
#[inline(always)]
pub fn elu_v<S: Simd>(s: S, x: S::V) -> S::V {
    // `0 < x` is false for NaN, which then takes `expm1(NaN)` = NaN.
    s.select_lt(s.splat(0.0), x, x, expm1_nonpositive_v(s, x))
}

/// `e^x - 1` for `x <= 0` (positive lanes give garbage), NaN gives NaN.
///
/// ELU runs after most convs of AtteNet, so it has its own path at about
/// half the cost of [`expm1_v`] (which evaluates a series and a full `exp`
/// and selects): with `x = n ln2 + r`, `|r| <= ln2 / 2`, and Cephes'
/// `q = e^r - 1 = r + r^2 P(r)`, `e^x - 1 = 2^n q + (2^n - 1)` in one fused
/// multiply-add. `n = 0` near 0, where `q` is accurate relative to itself;
/// for `n < 0` the result is at least `1 - e^-0.34 = 0.29` in magnitude, so
/// the rounding of both terms stays within an ulp or two of it.
#[inline(always)]
fn expm1_nonpositive_v<S: Simd>(s: S, x: S::V) -> S::V {
    // Clamp to [EXP_LO, 0] (input second: NaN survives) so `n` is in
    // [-126, 0], where `pow2i` is exact; below EXP_LO the result is -1.
    let xc = s.max(s.splat(EXP_LO), s.min(s.splat(0.0), x));
    let n = s.round(s.mul(xc, s.splat(LOG2E)));
    let r = s.mul_add(n, s.splat(-LN2_HI), xc);
    let r = s.mul_add(n, s.splat(-LN2_LO), r);
    let q = s.mul_add(s.mul(r, r), horner(s, r, &EXP_P), r);
    let scale = s.pow2i(n);
    s.mul_add(scale, q, s.sub(scale, s.splat(1.0)))
}

/// An element function, as a type so the dispatched code can be
/// instantiated per operation.
trait Op {
    /// Name used in error messages.
    const NAME: &'static str;
    fn apply<S: Simd>(s: S, x: S::V) -> S::V;
}

macro_rules! element_op {
    ($ty:ident, $name:literal, $f:ident) => {
        struct $ty;
        impl Op for $ty {
            const NAME: &'static str = $name;
            #[inline(always)]
            fn apply<S: Simd>(s: S, x: S::V) -> S::V {
                $f(s, x)
            }
        }
    };
}

element_op!(Tanh, "tanh", tanh_v);
element_op!(Relu, "relu", relu_v);
element_op!(Sigmoid, "sigmoid", sigmoid_v);
element_op!(Exp, "exp", exp_v);
element_op!(Elu, "elu", elu_v);

/// Applies `O` to every element; the ragged tail goes through a stack buffer
/// so no load or store ever leaves the slice.
#[inline(always)]
fn map_inplace<S: Simd, O: Op>(s: S, x: &mut [f32]) {
    const { assert!(S::LANES <= MAX_LANES) };
    let mut chunks = x.chunks_exact_mut(S::LANES);
    for c in &mut chunks {
        s.store_slice(c, O::apply(s, s.load_slice(c)));
    }
    let tail = chunks.into_remainder();
    if !tail.is_empty() {
        let mut buf = [0.0f32; MAX_LANES];
        buf[..tail.len()].copy_from_slice(tail);
        let y = O::apply(s, s.load_slice(&buf));
        s.store_slice(&mut buf, y);
        tail.copy_from_slice(&buf[..tail.len()]);
    }
}

/// Softmax of each `row_len` row of `x`, in place. The caller checked that
/// `row_len > 0` and divides `x.len()`.
#[inline(always)]
fn softmax_rows_body<S: Simd>(s: S, x: &mut [f32], row_len: usize) {
    const { assert!(S::LANES <= MAX_LANES) };
    // Checked by the caller already; repeated here so the body holds no
    // panic path of its own (`chunks_exact_mut(0)` would be one).
    if row_len == 0 {
        return;
    }
    let lanes = S::LANES;
    for row in x.chunks_exact_mut(row_len) {
        let split = row.len() - row.len() % lanes;
        let (body, tail) = row.split_at_mut(split);
        // Padding with -inf is neutral for the max and gives e^(-inf) = 0 in
        // the sum. A row holding NaN, +inf with -inf, or only -inf turns
        // entirely NaN, as the reference does.
        let mut buf = [f32::NEG_INFINITY; MAX_LANES];
        buf[..tail.len()].copy_from_slice(tail);

        let mut vmax = s.splat(f32::NEG_INFINITY);
        for c in body.chunks_exact(lanes) {
            vmax = s.max(vmax, s.load_slice(c));
        }
        if !tail.is_empty() {
            vmax = s.max(vmax, s.load_slice(&buf));
        }
        // Subtracting the max keeps every exponent <= 0: no overflow, and the
        // largest term is exactly 1, so the sum is at least 1.
        let m = s.splat(s.reduce_max(vmax));

        let mut vsum = s.splat(0.0);
        for c in body.chunks_exact_mut(lanes) {
            let e = exp_v(s, s.sub(s.load_slice(c), m));
            s.store_slice(c, e);
            vsum = s.add(vsum, e);
        }
        if !tail.is_empty() {
            let e = exp_v(s, s.sub(s.load_slice(&buf), m));
            vsum = s.add(vsum, e);
            s.store_slice(&mut buf, e);
        }

        let inv = s.splat(1.0 / s.reduce_add(vsum));
        for c in body.chunks_exact_mut(lanes) {
            s.store_slice(c, s.mul(s.load_slice(c), inv));
        }
        if !tail.is_empty() {
            let y = s.mul(s.load_slice(&buf), inv);
            s.store_slice(&mut buf, y);
            tail.copy_from_slice(&buf[..tail.len()]);
        }
    }
}

/// [`map_inplace`] of `O` as code for [`dispatch`].
struct Map<'a, O>(&'a mut [f32], std::marker::PhantomData<O>);

impl<O: Op> OnIsa for Map<'_, O> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd, const MR: usize, const NV: usize>(self, s: S) {
        map_inplace::<S, O>(s, self.0)
    }
}

/// [`softmax_rows_body`] as code for [`dispatch`].
struct Softmax<'a>(&'a mut [f32], usize);

impl OnIsa for Softmax<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd, const MR: usize, const NV: usize>(self, s: S) {
        softmax_rows_body(s, self.0, self.1)
    }
}

fn unsupported(op: &str, isa: Isa) -> Error {
    Error::Unsupported {
        what: format!("{op}: kernel path {isa} is not supported by this CPU"),
    }
}

/// Runs `O` over `x` on `isa`, or fails without touching `x` when the CPU
/// lacks `isa`.
fn dispatch_map<O: Op>(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch(isa, Map::<O>(x, std::marker::PhantomData)).ok_or_else(|| unsupported(O::NAME, isa))
}

/// `tanh` of every element of `x`, in place, on `isa`.
///
/// Fails with [`Error::Unsupported`], leaving `x` untouched, if the CPU
/// cannot run `isa`.
pub fn tanh_inplace(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch_map::<Tanh>(isa, x)
}

/// `max(x, 0)` of every element of `x`, in place, on `isa` (NaN stays NaN).
///
/// Fails with [`Error::Unsupported`], leaving `x` untouched, if the CPU
/// cannot run `isa`.
pub fn relu_inplace(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch_map::<Relu>(isa, x)
}

/// Logistic sigmoid of every element of `x`, in place, on `isa`.
///
/// Fails with [`Error::Unsupported`], leaving `x` untouched, if the CPU
/// cannot run `isa`.
pub fn sigmoid_inplace(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch_map::<Sigmoid>(isa, x)
}

/// `e^x` of every element of `x`, in place, on `isa`; see [`exp_v`] for the
/// overflow and underflow limits.
///
/// Fails with [`Error::Unsupported`], leaving `x` untouched, if the CPU
/// cannot run `isa`.
pub fn exp_inplace(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch_map::<Exp>(isa, x)
}

/// ELU (alpha 1) of every element of `x`, in place, on `isa`.
///
/// Fails with [`Error::Unsupported`], leaving `x` untouched, if the CPU
/// cannot run `isa`.
pub fn elu_inplace(isa: Isa, x: &mut [f32]) -> Result<()> {
    dispatch_map::<Elu>(isa, x)
}

/// Softmax over each consecutive row of `row_len` elements of `x`, in place,
/// on `isa`. The row maximum is subtracted first, so no input overflows.
///
/// Fails with [`Error::Invalid`] if `row_len` is 0 or does not divide
/// `x.len()`, and with [`Error::Unsupported`] if the CPU cannot run `isa`;
/// either way `x` is left untouched.
pub fn softmax_rows(isa: Isa, x: &mut [f32], row_len: usize) -> Result<()> {
    // `checked_rem` is `None` for `row_len == 0`.
    if x.len().checked_rem(row_len) != Some(0) {
        return Err(Error::invalid(
            "softmax_rows",
            format!(
                "slice of {} elements does not split into rows of {row_len}",
                x.len()
            ),
        ));
    }
    dispatch(isa, Softmax(x, row_len)).ok_or_else(|| unsupported("softmax_rows", isa))
}
