//! What the convolution kernels share: the register-tiled GEMM microkernel,
//! store-time activations, ragged-edge loads and stores, and the dispatch
//! from an [`Isa`] (through the one ladder, `isa::dispatch`) to a
//! `#[target_feature]` instantiation of generic code.
//!
//! Both Conv1D and Conv2D reduce to the same inner loop: an `M x NR` block
//! of outputs (M rows of the output, NR = NV vectors of output channels)
//! accumulates, over `segments` of `run` contiguous input values each, the
//! broadcast input times a row of packed weights. For a causal Conv1D a
//! segment is one tap (`run = c_in`); for an NHWC Conv2D it is one kernel
//! row (`run = kw * c_in`, contiguous in NHWC).

use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::isa::{Isa, OnIsa, dispatch};
use crate::kernels::simd::Simd;
use crate::kernels::vmath;

/// Activation applied when a kernel stores its outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Identity.
    None,
    /// `tanh`.
    Tanh,
    /// `max(0, x)`.
    Relu,
    /// `x` for `x > 0`, else `exp(x) - 1` (alpha 1).
    Elu,
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
}

/// Applies `act` to one vector.
#[inline(always)]
pub(crate) fn activate<S: Simd>(s: S, act: Activation, v: S::V) -> S::V {
    match act {
        Activation::None => v,
        Activation::Tanh => vmath::tanh_v(s, v),
        Activation::Relu => vmath::relu_v(s, v),
        Activation::Elu => vmath::elu_v(s, v),
        Activation::Sigmoid => vmath::sigmoid_v(s, v),
    }
}

/// Register tile of each path: (MR output rows, NV vectors, LANES per
/// vector), as declared once by [`Isa::tile`].
pub(crate) const fn tile_of(isa: Isa) -> (usize, usize, usize) {
    let t = isa.tile();
    (t.mr, t.nv, t.lanes)
}

/// Output channels per packed weight panel on `isa`.
pub(crate) const fn panel_width(isa: Isa) -> usize {
    let (_, nv, lanes) = tile_of(isa);
    nv * lanes
}

/// A bias as the kernels read it: `panels * nr` values, zero past the
/// `bias.len()` real output channels (and all zero without a bias), so a
/// panel's last vector can be loaded whole.
pub(crate) fn padded_bias(bias: Option<&[f32]>, panels: usize, nr: usize) -> AlignedBuffer {
    let mut padded = AlignedBuffer::zeros(panels * nr);
    if let Some(b) = bias {
        padded[..b.len()].copy_from_slice(b);
    }
    padded
}

/// Splits `len` rows into tiles of at most `mr` rows, as even as possible
/// (20 rows with MR 6 become 5+5+5+5, not 6+6+6+2).
#[derive(Clone, Copy, Debug)]
pub(crate) struct RowTiles {
    len: usize,
    /// Number of tiles.
    pub count: usize,
}

impl RowTiles {
    pub(crate) fn new(len: usize, mr: usize) -> Self {
        RowTiles {
            len,
            count: len.div_ceil(mr),
        }
    }

    /// Rows of tile `i`.
    pub(crate) fn get(&self, i: usize) -> std::ops::Range<usize> {
        (i * self.len / self.count)..((i + 1) * self.len / self.count)
    }
}

/// Where the microkernel reads: `segments` runs of `run` values, segment
/// `g` of output row `r` starting at `a[g * segment_stride + r * row_step]`,
/// against weights `w[(g * run + k) * NV * LANES ..]`, one panel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Operands<'a> {
    /// Starts at segment 0 of row 0.
    pub a: &'a [f32],
    pub segment_stride: usize,
    pub segments: usize,
    pub run: usize,
    pub row_step: usize,
    /// One panel: `[segments][run][NV * LANES]`.
    pub w: &'a [f32],
}

/// `acc[r][v] += sum_{g,k} a[g][r][k] * w[g][k][v]`.
///
/// The one place where kernel data is read through raw pointers: the
/// microkernel's loop over a segment's values must carry no bounds checks
/// (sliced rows leave one per value, which the compiler does not remove for
/// several rows), so every address the loops reach is checked against the
/// slices here, once per call, and the loops then read unchecked.
///
/// # Panics
/// If `op` reaches past its slices (a kernel bug).
#[inline(always)]
pub(crate) fn accumulate<S: Simd, const M: usize, const NV: usize>(
    s: S,
    acc: &mut [[S::V; NV]; M],
    op: Operands<'_>,
) {
    let nr = NV * S::LANES;
    if M == 0 || op.segments == 0 || op.run == 0 {
        return;
    }
    // The last value read: segment `segments - 1`, row `M - 1`, value
    // `run - 1`; the addresses grow with each index. The weights: the
    // segments' `segments * run` rows of `nr`.
    let a_end = (op.segments - 1)
        .checked_mul(op.segment_stride)
        .and_then(|n| n.checked_add((M - 1).checked_mul(op.row_step)?))
        .and_then(|n| n.checked_add(op.run));
    let w_end = op
        .segments
        .checked_mul(op.run)
        .and_then(|n| n.checked_mul(nr));
    assert!(
        a_end.is_some_and(|end| end <= op.a.len()) && w_end.is_some_and(|end| end <= op.w.len()),
        "accumulate reaches past its operands"
    );
    let (a, w) = (op.a.as_ptr(), op.w.as_ptr());
    // SAFETY: every offset below is at most the last one checked above:
    // `g * segment_stride + r * row_step + k < a_end <= a.len()` and
    // `(g * run + k) * nr + v * LANES + LANES <= w_end <= w.len()`.
    unsafe {
        for g in 0..op.segments {
            let ag = a.add(g * op.segment_stride);
            let wg = w.add(g * op.run * nr);
            for k in 0..op.run {
                let wk = wg.add(k * nr);
                let mut wv = [s.splat(0.0); NV];
                for (v, slot) in wv.iter_mut().enumerate() {
                    *slot = s.load(wk.add(v * S::LANES));
                }
                for (r, acc_row) in acc.iter_mut().enumerate() {
                    let x = s.splat(*ag.add(r * op.row_step + k));
                    for v in 0..NV {
                        acc_row[v] = s.mul_add(x, wv[v], acc_row[v]);
                    }
                }
            }
        }
    }
}

/// The widths of a panel's `NV` vectors: `LANES` for each one inside the
/// first `live` values, what is left of `live` for the one it cuts, 0 past
/// it (the last panel of an output may be partly past its channels).
#[inline(always)]
pub(crate) fn panel_widths<S: Simd, const NV: usize>(live: usize) -> [usize; NV] {
    std::array::from_fn(|v| live.saturating_sub(v * S::LANES).min(S::LANES))
}

/// Loads the `NV` vectors of a panel row from `src` (`widths` from
/// [`panel_widths`]; lanes past a width read as zero). A whole panel is
/// checked once, as one slice of `NV * LANES` values, so its loads need no
/// check of their own.
#[inline(always)]
pub(crate) fn load_panel<S: Simd, const NV: usize>(
    s: S,
    src: &[f32],
    widths: &[usize; NV],
) -> [S::V; NV] {
    if widths[NV - 1] == S::LANES {
        let src = &src[..NV * S::LANES];
        return std::array::from_fn(|v| s.load_slice(&src[v * S::LANES..]));
    }
    std::array::from_fn(|v| match widths[v] {
        0 => s.splat(0.0),
        w => load_partial(s, &src[v * S::LANES..], w),
    })
}

/// Stores the `NV` vectors of a panel row into `dst`, each up to its width
/// ([`load_panel`]'s counterpart).
#[inline(always)]
pub(crate) fn store_panel<S: Simd, const NV: usize>(
    s: S,
    dst: &mut [f32],
    widths: &[usize; NV],
    row: &[S::V; NV],
) {
    if widths[NV - 1] == S::LANES {
        let dst = &mut dst[..NV * S::LANES];
        for (v, &x) in row.iter().enumerate() {
            s.store_slice(&mut dst[v * S::LANES..], x);
        }
        return;
    }
    for (v, (&w, &x)) in widths.iter().zip(row).enumerate() {
        if w > 0 {
            store_partial(s, &mut dst[v * S::LANES..], x, w);
        }
    }
}

/// Loads `src[..width]`, `width <= LANES`; the rest of the vector is zero.
#[inline(always)]
pub(crate) fn load_partial<S: Simd>(s: S, src: &[f32], width: usize) -> S::V {
    if width == S::LANES {
        return s.load_slice(src);
    }
    let mut buf = [0.0f32; 16];
    buf[..width].copy_from_slice(&src[..width]);
    s.load_slice(&buf)
}

/// Stores the first `width <= LANES` lanes of `v` into `dst[..width]`.
#[inline(always)]
pub(crate) fn store_partial<S: Simd>(s: S, dst: &mut [f32], v: S::V, width: usize) {
    if width == S::LANES {
        s.store_slice(dst, v);
        return;
    }
    let mut buf = [0.0f32; 16];
    s.store_slice(&mut buf, v);
    dst[..width].copy_from_slice(&buf[..width]);
}

/// Asks for the cache line holding `p` in a writable state, so that a store
/// to it later does not wait for the line to be read first. A hint only: it
/// never faults and does nothing off x86-64.
#[inline(always)]
pub(crate) fn prefetch_for_write(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads and writes nothing architecturally and never
    // faults, whatever the address; SSE is part of x86-64.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_ET0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_ET0>(p.cast::<i8>())
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// A kernel whose parallel items are written once, generic over the ISA
/// and its register tile.
pub(crate) trait TiledKernel: Sync {
    /// What one item writes: the parts of the outputs it alone owns (the
    /// blocks of an [`OutputGrid`](crate::kernels::parallel::OutputGrid)).
    type Out<'b>;
    /// Runs item `item` with vector ops `s` and an `MR x NV` register tile.
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        out: Self::Out<'_>,
    );
}

/// Runs `item` of `kernel` on `isa`'s instantiation, writing `out`. `isa`
/// must be available: kernels are packed only for available paths.
pub(crate) fn run_on<K: TiledKernel>(isa: Isa, kernel: &K, item: usize, out: K::Out<'_>) {
    struct Item<'a, 'b, K: TiledKernel>(&'a K, usize, K::Out<'b>);
    impl<K: TiledKernel> OnIsa for Item<'_, '_, K> {
        type Output = ();
        #[inline(always)]
        fn run<S: Simd, const MR: usize, const NV: usize>(self, s: S) {
            self.0.run_item::<S, MR, NV>(s, self.1, self.2)
        }
    }
    if dispatch(isa, Item(kernel, item, out)).is_none() {
        panic!("kernels are packed for {isa} only after checking the CPU");
    }
}

/// Calls `$tile::<S, M, NV>(...)` with the const `M` equal to the runtime
/// row count `$m` (1..=MR).
macro_rules! with_rows {
    ($m:expr, $mr:expr, |$M:ident| $call:expr) => {
        match $m {
            1 => {
                const $M: usize = 1;
                $call
            }
            2 => {
                const $M: usize = 2;
                $call
            }
            3 => {
                const $M: usize = 3;
                $call
            }
            4 => {
                const $M: usize = 4;
                $call
            }
            5 if $mr >= 5 => {
                const $M: usize = 5;
                $call
            }
            6 if $mr >= 6 => {
                const $M: usize = 6;
                $call
            }
            7 if $mr >= 7 => {
                const $M: usize = 7;
                $call
            }
            8 if $mr >= 8 => {
                const $M: usize = 8;
                $call
            }
            n => unreachable!("a tile of {n} rows exceeds MR {}", $mr),
        }
    };
}
pub(crate) use with_rows;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_tiles_are_even_and_cover_everything() {
        let t = RowTiles::new(20, 6);
        let tiles: Vec<_> = (0..t.count).map(|i| t.get(i)).collect();
        assert_eq!(tiles, vec![0..5, 5..10, 10..15, 15..20]);
        for len in 1..100 {
            for mr in 1..=8 {
                let t = RowTiles::new(len, mr);
                let mut next = 0;
                for i in 0..t.count {
                    let r = t.get(i);
                    assert_eq!(r.start, next);
                    assert!(!r.is_empty() && r.len() <= mr);
                    next = r.end;
                }
                assert_eq!(next, len);
            }
        }
    }
}
