//! Dilated causal Conv1D (and the time-distributed linear layer, its k = 1
//! case) over time-major `[T, C]` sequences.
//!
//! A causal conv in this layout is a sum of K shifted GEMMs: tap `j` adds
//! `x[t - (k-1-j)d] · W_j` to output row `t`. For a tile of output rows the
//! taps whose source rows all lie in the causal zero padding (before step 0)
//! or in known-zero input (at or past `in_valid`, the empty prediction frames
//! of IA-TCNN's first layer) are skipped: the tap range is computed per tile,
//! nothing is multiplied by a padding zero except the few rows of a tile that
//! straddles the border.
//!
//! Weights are packed at load time into panels of `NR` output channels,
//! `[panel][tap][c_in][NR]`, so the microkernel streams them contiguously and
//! keeps an `MR x NR` block of outputs in registers across all taps. Bias,
//! residual add and activation are applied when the block is stored.
//!
//! Buffers follow [`SeqLayout`]: each batch element is `pad + len` rows of
//! `channels`, the first `pad` rows zero, so a tile may read up to `MR - 1`
//! rows before step 0 without a bounds branch.

use std::ops::Range;

use crate::error::{Error, Problems, Result};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::{SendPtr, ThreadPool};
use crate::kernels::simd::Simd;
pub use crate::kernels::tile::Activation;
use crate::kernels::tile::{
    MAX_MR, Operands, RowTiles, TiledKernel, accumulate, activate, load_partial, panel_width,
    run_on, store_partial, tile_of, with_rows,
};

/// Zero rows in front of every sequence in a conv input buffer. At least
/// the largest `MR - 1` of any path.
pub const SEQ_PAD: usize = 16;
const _: () = assert!(
    SEQ_PAD + 1 >= MAX_MR,
    "a row tile may read MR - 1 rows before step 0"
);

/// Shape of one causal conv layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv1dShape {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Taps per filter.
    pub kernel: usize,
    /// Step between taps.
    pub dilation: usize,
}

impl Conv1dShape {
    /// A linear layer viewed as a 1-tap conv.
    pub fn linear(c_in: usize, c_out: usize) -> Self {
        Conv1dShape {
            c_in,
            c_out,
            kernel: 1,
            dilation: 1,
        }
    }

    /// How many steps back tap `j` reads: `(kernel - 1 - j) * dilation`.
    pub fn shift(&self, j: usize) -> usize {
        (self.kernel - 1 - j) * self.dilation
    }

    /// The taps that touch at least one real input row for output rows
    /// `rows`, when input rows `in_valid..` are zero. Empty when none do.
    pub fn live_taps(&self, rows: Range<usize>, in_valid: usize) -> Range<usize> {
        if rows.is_empty() || in_valid == 0 {
            return 0..0;
        }
        // Tap j is live iff shift(j) is in [first - in_valid + 1, last].
        let lo_shift = (rows.start + 1).saturating_sub(in_valid);
        let hi_shift = rows.end - 1;
        let d = self.dilation;
        let q_lo = lo_shift.div_ceil(d);
        let q_hi = (hi_shift / d).min(self.kernel - 1);
        if q_lo > q_hi {
            return 0..0;
        }
        (self.kernel - 1 - q_hi)..(self.kernel - q_lo)
    }
}

/// Where a batch of time-major sequences lives in one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeqLayout {
    /// Sequences.
    pub batch: usize,
    /// Steps per sequence.
    pub len: usize,
    /// Values per step.
    pub channels: usize,
    /// Zero rows before each sequence.
    pub pad: usize,
}

impl SeqLayout {
    /// A layout with [`SEQ_PAD`] zero rows per sequence: a conv input.
    pub fn padded(batch: usize, len: usize, channels: usize) -> Self {
        SeqLayout {
            batch,
            len,
            channels,
            pad: SEQ_PAD,
        }
    }

    /// A dense layout without padding rows.
    pub fn dense(batch: usize, len: usize, channels: usize) -> Self {
        SeqLayout {
            batch,
            len,
            channels,
            pad: 0,
        }
    }

    /// Elements from one sequence's start to the next.
    pub fn batch_stride(&self) -> usize {
        (self.pad + self.len) * self.channels
    }

    /// Elements the whole buffer needs.
    pub fn buffer_len(&self) -> usize {
        self.batch * self.batch_stride()
    }

    /// Index of value `c` at step `t` of sequence `b`.
    pub fn index(&self, b: usize, t: usize, c: usize) -> usize {
        b * self.batch_stride() + (self.pad + t) * self.channels + c
    }

    /// Range of the `channels` values at step `t` of sequence `b`.
    pub fn row(&self, b: usize, t: usize) -> Range<usize> {
        let start = self.index(b, t, 0);
        start..start + self.channels
    }
}

/// A conv layer's weights packed for one kernel path.
#[derive(Clone, Debug)]
pub struct PackedConv1d {
    shape: Conv1dShape,
    isa: Isa,
    /// Output channels per panel.
    nr: usize,
    panels: usize,
    /// `[panel][tap][c_in][nr]`, zero past `c_out`.
    weights: Vec<f32>,
    /// `[panel * nr]`, zero past `c_out`.
    bias: Vec<f32>,
}

impl PackedConv1d {
    /// Packs PyTorch Conv1d weights `[c_out, c_in, kernel]` and `bias [c_out]`
    /// for `isa` (which must be available on this CPU).
    pub fn pack(isa: Isa, shape: Conv1dShape, weight: &[f32], bias: &[f32]) -> Result<Self> {
        let isa = isa.require()?;
        let Conv1dShape {
            c_in,
            c_out,
            kernel,
            dilation,
        } = shape;
        if c_in == 0 || c_out == 0 || kernel == 0 || dilation == 0 {
            return Err(Error::invalid(
                "conv1d",
                format!("degenerate shape {shape:?}"),
            ));
        }
        let want = c_out
            .checked_mul(c_in)
            .and_then(|n| n.checked_mul(kernel))
            .ok_or_else(|| Error::invalid("conv1d", format!("shape {shape:?} overflows")))?;
        if weight.len() != want || bias.len() != c_out {
            return Err(Error::invalid(
                "conv1d",
                format!(
                    "weight has {} values and bias {}, shape {shape:?} needs {want} and {c_out}",
                    weight.len(),
                    bias.len()
                ),
            ));
        }
        let nr = panel_width(isa);
        let panels = c_out.div_ceil(nr);
        let mut packed = vec![0.0f32; panels * kernel * c_in * nr];
        for o in 0..c_out {
            let (p, n) = (o / nr, o % nr);
            for i in 0..c_in {
                for j in 0..kernel {
                    packed[((p * kernel + j) * c_in + i) * nr + n] =
                        weight[(o * c_in + i) * kernel + j];
                }
            }
        }
        let mut padded_bias = vec![0.0f32; panels * nr];
        padded_bias[..c_out].copy_from_slice(bias);
        Ok(PackedConv1d {
            shape,
            isa,
            nr,
            panels,
            weights: packed,
            bias: padded_bias,
        })
    }

    /// Packs a PyTorch Linear `weight [c_out, c_in]`, `bias [c_out]`.
    pub fn pack_linear(
        isa: Isa,
        c_in: usize,
        c_out: usize,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<Self> {
        Self::pack(isa, Conv1dShape::linear(c_in, c_out), weight, bias)
    }

    /// The layer's shape.
    pub fn shape(&self) -> Conv1dShape {
        self.shape
    }

    /// The path the weights were packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }
}

/// One call of [`conv1d`]: where to read, where to write, what to fuse.
pub struct Conv1dArgs<'a> {
    /// Input sequences, laid out by `in_layout` (`channels == c_in`).
    pub input: &'a [f32],
    /// Layout of `input`; needs `pad >= MR - 1` when `kernel > 1`.
    pub in_layout: SeqLayout,
    /// Input steps `in_valid..` hold zeros and are skipped.
    pub in_valid: usize,
    /// Output buffer, laid out by `out_layout` (`channels == c_out`).
    pub output: &'a mut [f32],
    /// Layout of `output`; its step `r` is the conv's step `out_start + r`.
    pub out_layout: SeqLayout,
    /// First conv step computed (the head only needs the prediction steps).
    pub out_start: usize,
    /// Added before the activation, indexed by conv step (`channels == c_out`).
    pub residual: Option<(&'a [f32], SeqLayout)>,
    /// Applied at store time.
    pub activation: Activation,
}

/// Runs `conv` on `args`, spread over `pool`. Each parallel item is one
/// (sequence, panel) pair, so any thread count gives identical results.
pub fn conv1d(pool: &ThreadPool, conv: &PackedConv1d, args: Conv1dArgs<'_>) -> Result<()> {
    check_args(conv, &args)?;
    let (mr, _, _) = tile_of(conv.isa);
    let job = Job {
        conv,
        input: args.input.as_ptr(),
        in_layout: args.in_layout,
        in_valid: args.in_valid,
        output: SendPtr(args.output.as_mut_ptr()),
        out_layout: args.out_layout,
        out_start: args.out_start,
        residual: args.residual.map(|(r, l)| (r.as_ptr(), l)),
        activation: args.activation,
        tiles: RowTiles::new(args.out_layout.len, mr),
    };
    let items = args.in_layout.batch * conv.panels;
    pool.run(items, &|item| run_on(conv.isa, &job, item));
    Ok(())
}

fn check_args(conv: &PackedConv1d, a: &Conv1dArgs<'_>) -> Result<()> {
    let s = conv.shape;
    let (mr, _, _) = tile_of(conv.isa);
    let mut bad = Problems::new();
    if a.in_layout.channels != s.c_in {
        bad.push(format!(
            "input has {} channels, conv wants {}",
            a.in_layout.channels, s.c_in
        ));
    }
    if a.out_layout.channels != s.c_out {
        bad.push(format!(
            "output has {} channels, conv makes {}",
            a.out_layout.channels, s.c_out
        ));
    }
    if a.out_layout.batch != a.in_layout.batch {
        bad.push("input and output batch differ");
    }
    if a.out_start + a.out_layout.len > a.in_layout.len {
        bad.push("output steps run past the input");
    }
    if a.in_valid > a.in_layout.len {
        bad.push("in_valid is past the input length");
    }
    if s.kernel > 1 && a.in_layout.pad + 1 < mr {
        bad.push(format!("input needs at least {} padding rows", mr - 1));
    }
    if a.input.len() < a.in_layout.buffer_len() {
        bad.push("input buffer shorter than its layout");
    }
    if a.output.len() < a.out_layout.buffer_len() {
        bad.push("output buffer shorter than its layout");
    }
    if let Some((r, l)) = a.residual {
        if l.channels != s.c_out
            || l.batch != a.in_layout.batch
            || l.len < a.out_start + a.out_layout.len
        {
            bad.push("residual layout does not match the output");
        }
        if r.len() < l.buffer_len() {
            bad.push("residual buffer shorter than its layout");
        }
    }
    bad.into_result("conv1d call")
}

/// Everything a parallel item needs, as raw pointers checked by `check_args`.
struct Job<'a> {
    conv: &'a PackedConv1d,
    input: *const f32,
    in_layout: SeqLayout,
    in_valid: usize,
    output: SendPtr,
    out_layout: SeqLayout,
    out_start: usize,
    residual: Option<(*const f32, SeqLayout)>,
    activation: Activation,
    tiles: RowTiles,
}

// SAFETY: the pointers come from slices borrowed for the whole `conv1d`
// call; items read shared inputs and write disjoint output regions.
unsafe impl Sync for Job<'_> {}

impl TiledKernel for Job<'_> {
    /// All row tiles of one (sequence, panel) pair: the panel's weights stay
    /// in cache while the tiles run.
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let (b, panel) = (item / self.conv.panels, item % self.conv.panels);
        for i in 0..self.tiles.count {
            let rows = self.tiles.get(i);
            with_rows!(rows.len(), MR, |M| tile::<S, M, NV>(
                s, self, b, panel, rows
            ));
        }
    }
}

/// One `M x (NV * LANES)` output block: accumulate over the live taps, then
/// bias, residual and activation at store time. `rows` are output-layout rows.
#[inline(always)]
fn tile<S: Simd, const M: usize, const NV: usize>(
    s: S,
    job: &Job<'_>,
    b: usize,
    panel: usize,
    rows: Range<usize>,
) {
    let conv = job.conv;
    let shape = conv.shape;
    let (c_in, c_out, nr) = (shape.c_in, shape.c_out, conv.nr);
    let t0 = job.out_start + rows.start;
    let taps = shape.live_taps(t0..t0 + M, job.in_valid);
    let in_layout = job.in_layout;
    let mut acc = [[s.splat(0.0); NV]; M];

    if let Some(first) = taps.clone().next() {
        // Segments are the live taps: tap j reads rows `t0 + r - shift(j)`,
        // and consecutive taps are `dilation` rows apart.
        let first_row = in_layout.pad + t0 - shape.shift(first);
        // SAFETY: `check_args` verified the input buffer covers `in_layout`;
        // live taps read rows `t0 + r - shift` in [-(M-1), len), never more
        // than `pad >= MR - 1` rows before a sequence's step 0. Packed
        // weights hold `kernel * c_in * nr` values per panel, `panel < panels`.
        unsafe {
            let seq = job.input.add(b * in_layout.batch_stride());
            let op = Operands {
                a: seq.add(first_row * c_in),
                segment_stride: shape.dilation * c_in,
                segments: taps.len(),
                run: c_in,
                row_step: c_in,
                w: conv
                    .weights
                    .as_ptr()
                    .add((panel * shape.kernel + first) * c_in * nr),
                nr,
            };
            accumulate::<S, M, NV>(s, &mut acc, op);
        }
    }

    for (r, acc_row) in acc.iter().enumerate() {
        let t = t0 + r;
        let out_row = job.out_layout.index(b, rows.start + r, 0);
        for (v, &sum) in acc_row.iter().enumerate() {
            let col = panel * nr + v * S::LANES;
            if col >= c_out {
                break;
            }
            let width = (c_out - col).min(S::LANES);
            // SAFETY: `bias` holds `panels * nr` values and `col < panels * nr`.
            let mut y = s.add(sum, unsafe { s.load(conv.bias.as_ptr().add(col)) });
            if let Some((res, layout)) = job.residual {
                let at = layout.index(b, t, col);
                // SAFETY: `check_args` verified the residual buffer covers its
                // layout; `width` values from `col` are inside the row.
                let rv = unsafe { load_partial(s, res.add(at), width) };
                y = s.add(y, rv);
            }
            y = activate(s, job.activation, y);
            // SAFETY: `check_args` verified the output covers `out_layout`;
            // this item alone writes sequence `b`, columns of `panel`.
            unsafe { store_partial(s, job.output.0.add(out_row + col), y, width) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_taps_match_a_brute_force_count() {
        for kernel in [1, 2, 5, 30] {
            for dilation in [1, 2, 3, 7] {
                let shape = Conv1dShape {
                    c_in: 1,
                    c_out: 1,
                    kernel,
                    dilation,
                };
                for len in [1, 5, 20, 50] {
                    for in_valid in [0, 1, 8, len] {
                        for start in 0..len {
                            for m in 1..=(len - start).min(8) {
                                let rows = start..start + m;
                                let want: Vec<usize> = (0..kernel)
                                    .filter(|&j| {
                                        let sh = shape.shift(j);
                                        rows.clone().any(|t| sh <= t && t - sh < in_valid)
                                    })
                                    .collect();
                                let got: Vec<usize> =
                                    shape.live_taps(rows.clone(), in_valid).collect();
                                assert_eq!(
                                    got, want,
                                    "k {kernel} d {dilation} rows {rows:?} valid {in_valid}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
