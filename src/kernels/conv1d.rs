//! Dilated causal Conv1D (and the time-distributed linear layer, its k = 1
//! case) over time-major `[T, C]` sequences.
//!
//! A causal conv in this layout is a sum of K shifted GEMMs: tap `j` adds
//! `x[t - (k-1-j)d] · W_j` to output row `t`. Tap `j` is live only for the
//! output rows whose source row lies at or after step 0 and before
//! `in_valid` (the empty prediction frames of IA-TCNN's first layer are
//! known zeros), and those rows are one contiguous range. So a conv with
//! `k > 1` runs tap by tap, each tap over exactly its live rows in tiles of
//! up to `MR` rows, accumulating into the output rows of the panel: nothing
//! is multiplied by a padding zero. (Tiling output rows and summing every
//! tap live for any row of the tile multiplied zeros wherever the live
//! windows of a tile's rows differ: 41% of the MACs of IA-TCNN xy's first
//! layer with AVX-512's 8-row tiles.) A tile's rows are `MR` steps of one
//! sequence, or, where a tap is live on few steps (a first layer over 8
//! observed frames, a Toom-Cook point conv over 2 blocks), one step of `MR`
//! sequences: a parallel item holds `MR` sequences, so those tiles are
//! full. The tap's weights stay in L1 while its row tiles run. The extra
//! load and store of the accumulators per tap cost about `2 / c_in` of the
//! work. A linear layer is the one-tap case.
//!
//! Weights are packed at load time into panels of `NR` output channels,
//! `[panel][tap][c_in][NR]`, so the microkernel streams them contiguously.
//! Bias, residual add and activation are applied to the panel's rows after
//! the last tap.
//!
//! Buffers follow [`SeqLayout`]: each batch element is `pad + len` rows of
//! `channels`. The kernel reads only input rows in `[0, in_valid)`, so the
//! padding rows and the rows from `in_valid` on may hold anything.

use std::ops::Range;

use crate::error::{Error, Problems, Result};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::isa::Isa;
pub use crate::kernels::layout::SeqLayout;
use crate::kernels::parallel::{BlockMut, Blocks, OutputGrid, ThreadPool};
use crate::kernels::simd::Simd;
pub use crate::kernels::tile::Activation;
use crate::kernels::tile::{
    Operands, RowTiles, TiledKernel, accumulate, activate, load_panel, padded_bias, panel_width,
    panel_widths, run_on, store_panel, tile_of, with_rows,
};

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
    weights: AlignedBuffer,
    /// `[panel * nr]`, zero past `c_out`.
    bias: AlignedBuffer,
}

impl PackedConv1d {
    /// Packs PyTorch Conv1d weights `[c_out, c_in, kernel]` and `bias [c_out]`
    /// for `isa` (which must be available on this CPU).
    pub fn pack(isa: Isa, shape: Conv1dShape, weight: &[f32], bias: &[f32]) -> Result<Self> {
        let isa = isa.require()?;
        check_weights(shape, weight, bias)?;
        let Conv1dShape {
            c_in,
            c_out,
            kernel,
            ..
        } = shape;
        let nr = panel_width(isa);
        let panels = c_out.div_ceil(nr);
        let mut packed = AlignedBuffer::zeros(panels * kernel * c_in * nr);
        for o in 0..c_out {
            let (p, n) = (o / nr, o % nr);
            for i in 0..c_in {
                for j in 0..kernel {
                    packed[((p * kernel + j) * c_in + i) * nr + n] =
                        weight[(o * c_in + i) * kernel + j];
                }
            }
        }
        Ok(PackedConv1d {
            shape,
            isa,
            nr,
            panels,
            weights: packed,
            bias: padded_bias(Some(bias), panels, nr),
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

/// Checks PyTorch Conv1d weights `[c_out, c_in, kernel]` and `bias [c_out]`
/// against `shape`.
pub(crate) fn check_weights(shape: Conv1dShape, weight: &[f32], bias: &[f32]) -> Result<()> {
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
    Ok(())
}

/// One call of [`conv1d`]: where to read, where to write, what to fuse.
pub struct Conv1dArgs<'a> {
    /// Input sequences, laid out by `in_layout` (`channels == c_in`).
    pub input: &'a [f32],
    /// Layout of `input`.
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

/// Sequences one parallel item runs together, tap by tap: the register
/// tile's MR rows. Each tap's weights (`c_in x NR`, tens of KB) are then
/// read from L1 for all of them instead of streaming the whole panel (up to
/// a MB) from L2 or L3 once per sequence, and a tap live on fewer than MR
/// steps of each sequence still fills whole tiles, one step of the MR
/// sequences each ([`TileAxis::Sequences`]).
fn sequences_per_item(isa: Isa) -> usize {
    tile_of(isa).0
}

/// Runs `conv` on `args`, spread over `pool`. Each parallel item is one
/// panel of output channels for up to MR sequences (the register tile's
/// rows), and each output value is summed in the same order whatever the
/// item, so any thread count gives identical results.
pub fn conv1d(pool: &ThreadPool, conv: &PackedConv1d, args: Conv1dArgs<'_>) -> Result<()> {
    check_call(conv.shape, &args)?;
    let (job, mut grid) = Job::new(conv, args);
    pool.run_grid([&mut grid], &|item, [out]| {
        run_on(conv.isa, &job, item, out)
    })
}

/// Runs `N` independent conv calls as one parallel job, so that short calls
/// (the Toom-Cook path's point convs) share one fork and join.
pub(crate) fn conv1d_each<const N: usize>(
    pool: &ThreadPool,
    calls: [(&PackedConv1d, Conv1dArgs<'_>); N],
) -> Result<()> {
    for (conv, args) in &calls {
        check_call(conv.shape, args)?;
    }
    let mut jobs = calls.map(|(conv, args)| Job::new(conv, args));
    pool.run_grids(
        jobs.each_mut().map(|(job, grid)| (&*job, grid)),
        &|job, item, out| run_on(job.conv.isa, job, item, out),
    );
    Ok(())
}

/// Checks a call of a conv of `shape` against its buffers and layouts.
pub(crate) fn check_call(s: Conv1dShape, a: &Conv1dArgs<'_>) -> Result<()> {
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

/// What a conv call applies when it stores, and where its output rows
/// are: its step `r` is the conv's step `start + r`. Shared with the
/// Toom-Cook output transform, which stores the same way.
#[derive(Clone, Copy)]
pub(crate) struct Store<'a> {
    pub layout: SeqLayout,
    pub start: usize,
    pub residual: Option<(&'a [f32], SeqLayout)>,
    pub activation: Activation,
}

impl<'a> Store<'a> {
    /// The store of a call `check_call` has accepted, and its output.
    pub(crate) fn of(args: Conv1dArgs<'a>) -> (Self, &'a mut [f32]) {
        let store = Store {
            layout: args.out_layout,
            start: args.out_start,
            residual: args.residual,
            activation: args.activation,
        };
        (store, args.output)
    }
}

/// Everything a parallel item reads, checked by `check_call`.
struct Job<'a> {
    conv: &'a PackedConv1d,
    input: &'a [f32],
    in_layout: SeqLayout,
    in_valid: usize,
    out: Store<'a>,
    /// Sequences per parallel item ([`sequences_per_item`]).
    group: usize,
}

impl<'a> Job<'a> {
    /// The job of a call `check_call` has accepted, and its output cut into
    /// the items' blocks: rows of `group` sequences by panels.
    fn new(conv: &'a PackedConv1d, args: Conv1dArgs<'a>) -> (Self, OutputGrid<'a>) {
        let (input, in_layout, in_valid) = (args.input, args.in_layout, args.in_valid);
        let (out, output) = Store::of(args);
        let sequence_rows = out.layout.pad + out.layout.len;
        let group = sequences_per_item(conv.isa);
        let blocks = Blocks::rows(
            out.layout.channels,
            in_layout.batch.div_ceil(group),
            group * sequence_rows,
        )
        .with_col_blocks(conv.nr);
        let job = Job {
            conv,
            input,
            in_layout,
            in_valid,
            out,
            group,
        };
        (job, OutputGrid::new(output, blocks))
    }

    /// Row of the item's block that holds output step `r` of sequence `b`,
    /// the block starting at sequence `first`.
    fn block_row(&self, first: usize, b: usize, r: usize) -> usize {
        (b - first) * self.block_rows_per_sequence() + self.out.layout.pad + r
    }

    /// Rows of an item's block from one sequence's step to the next's.
    fn block_rows_per_sequence(&self) -> usize {
        self.out.layout.pad + self.out.layout.len
    }
}

impl TiledKernel for Job<'_> {
    type Out<'b> = BlockMut<'b>;

    /// All output rows of one panel for a group of sequences.
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut out: BlockMut<'_>,
    ) {
        let (group, panel) = (item / self.conv.panels, item % self.conv.panels);
        let first = group * self.group;
        let sequences = first..(first + self.group).min(self.in_layout.batch);
        tap_by_tap::<S, MR, NV>(s, self, sequences, panel, &mut out);
    }
}

/// The conv for one panel of `sequences`, into their block `out`: bias
/// into the panel's output rows, then every tap over exactly its live rows
/// of each sequence, then residual and activation.
#[inline(always)]
fn tap_by_tap<S: Simd, const MR: usize, const NV: usize>(
    s: S,
    job: &Job<'_>,
    sequences: Range<usize>,
    panel: usize,
    out: &mut BlockMut<'_>,
) {
    let conv = job.conv;
    let shape = conv.shape;
    let len = job.out.layout.len;
    let first_sequence = sequences.start;
    let tile = |b: usize, axis: TileAxis| Tile {
        job,
        b,
        first_sequence,
        panel,
        axis,
    };
    if shape.kernel == 1 && job.out.start + len <= job.in_valid {
        // One tap live on every row (a linear layer): each tile starts from
        // the bias and ends in the epilogue, with no partial sums stored.
        let tiles = RowTiles::new(len, MR);
        for (b, i) in sequences.flat_map(|b| (0..tiles.count).map(move |i| (b, i))) {
            let rows = tiles.get(i);
            with_rows!(rows.len(), MR, |M| tap_tile::<S, M, NV, true>(
                s,
                tile(b, TileAxis::Time),
                0,
                job.out.start + rows.start,
                out
            ));
        }
        return;
    }
    let widths = job.panel_widths::<S, NV>(panel);
    let bias = load_panel(s, &conv.bias[panel * conv.nr..], &widths);
    for (b, r) in sequences
        .clone()
        .flat_map(|b| (0..len).map(move |r| (b, r)))
    {
        let row = out.row_mut(job.block_row(first_sequence, b, r));
        store_panel(s, row, &widths, &bias);
    }
    for j in 0..shape.kernel {
        let shift = shape.shift(j);
        // Conv steps t with source t - shift in [0, in_valid), inside the
        // computed steps [out_start, out_start + len).
        let first = job.out.start.max(shift);
        let end = (job.out.start + len).min(shift + job.in_valid);
        if first >= end {
            continue;
        }
        let steps = RowTiles::new(end - first, MR);
        let across = RowTiles::new(sequences.len(), MR);
        if across.count * (end - first) < steps.count * sequences.len() {
            // Fewer, fuller tiles: one step of up to MR sequences each.
            for (t, i) in (first..end).flat_map(|t| (0..across.count).map(move |i| (t, i))) {
                let rows = across.get(i);
                with_rows!(rows.len(), MR, |M| tap_tile::<S, M, NV, false>(
                    s,
                    tile(sequences.start + rows.start, TileAxis::Sequences),
                    j,
                    t,
                    out
                ));
            }
            continue;
        }
        for (b, i) in sequences
            .clone()
            .flat_map(|b| (0..steps.count).map(move |i| (b, i)))
        {
            let rows = steps.get(i);
            with_rows!(rows.len(), MR, |M| tap_tile::<S, M, NV, false>(
                s,
                tile(b, TileAxis::Time),
                j,
                first + rows.start,
                out
            ));
        }
    }
    if job.out.residual.is_none() && job.out.activation == Activation::None {
        return;
    }
    for (b, r) in sequences.flat_map(|b| (0..len).map(move |r| (b, r))) {
        let row = out.row_mut(job.block_row(first_sequence, b, r));
        let mut y = load_panel(s, row, &widths);
        job.epilogue(s, b, job.out.start + r, panel, &widths, &mut y);
        store_panel(s, row, &widths, &y);
    }
}

impl Job<'_> {
    /// The widths of panel `panel`'s vectors ([`panel_widths`]).
    #[inline(always)]
    fn panel_widths<S: Simd, const NV: usize>(&self, panel: usize) -> [usize; NV] {
        panel_widths::<S, NV>(
            self.out
                .layout
                .channels
                .saturating_sub(panel * self.conv.nr),
        )
    }

    /// Residual and activation on the panel's sums `y` of step `t` of
    /// sequence `b`.
    #[inline(always)]
    fn epilogue<S: Simd, const NV: usize>(
        &self,
        s: S,
        b: usize,
        t: usize,
        panel: usize,
        widths: &[usize; NV],
        y: &mut [S::V; NV],
    ) {
        if let Some((res, layout)) = self.out.residual {
            let r = load_panel(s, &res[layout.index(b, t, panel * self.conv.nr)..], widths);
            for (y, r) in y.iter_mut().zip(r) {
                *y = s.add(*y, r);
            }
        }
        for y in y.iter_mut() {
            *y = activate(s, self.out.activation, *y);
        }
    }
}

/// Which rows a tile works on: from sequence `b` of the item's block
/// (which starts at `first_sequence`) along `axis`, one panel.
#[derive(Clone, Copy)]
struct Tile<'j, 'a> {
    job: &'j Job<'a>,
    b: usize,
    first_sequence: usize,
    panel: usize,
    axis: TileAxis,
}

/// How a tile's rows follow each other. Either way each output value sums
/// its taps in the same order, so the choice never changes a bit.
#[derive(Clone, Copy, PartialEq, Eq)]
enum TileAxis {
    /// Consecutive steps of one sequence.
    Time,
    /// One step of consecutive sequences: a tap live on few steps of each
    /// sequence (a first layer over the observed frames, the Toom-Cook
    /// point convs over a few blocks, the agent frame's short histories).
    Sequences,
}

impl Tile<'_, '_> {
    /// The sequence and conv step of the tile's row `r`, its first row at
    /// step `t0`.
    #[inline(always)]
    fn at(&self, t0: usize, r: usize) -> (usize, usize) {
        match self.axis {
            TileAxis::Time => (self.b, t0 + r),
            TileAxis::Sequences => (self.b + r, t0),
        }
    }
}

/// Adds tap `j` to `M` output rows from conv step `t0` on, all live for
/// that tap: the rows' partial sums are loaded, the tap's `c_in` run is
/// accumulated in registers, and they are stored back. With `WHOLE` (the
/// tap is the conv's only one) the sums start from the bias instead, and
/// the residual and activation are applied before the one store.
#[inline(always)]
fn tap_tile<S: Simd, const M: usize, const NV: usize, const WHOLE: bool>(
    s: S,
    tile: Tile<'_, '_>,
    j: usize,
    t0: usize,
    out: &mut BlockMut<'_>,
) {
    let Tile {
        job,
        b,
        first_sequence,
        panel,
        axis,
    } = tile;
    let conv = job.conv;
    let shape = conv.shape;
    let (c_in, nr) = (shape.c_in, conv.nr);
    let first_row = job.block_row(first_sequence, b, t0 - job.out.start);
    let (row_step, in_row_step) = match axis {
        TileAxis::Time => (1, c_in),
        TileAxis::Sequences => (job.block_rows_per_sequence(), job.in_layout.batch_stride()),
    };
    let widths = job.panel_widths::<S, NV>(panel);
    let mut acc = [[s.splat(0.0); NV]; M];
    if WHOLE {
        let bias = load_panel(s, &conv.bias[panel * nr..], &widths);
        acc = [bias; M];
    } else {
        for (r, acc_row) in acc.iter_mut().enumerate() {
            *acc_row = load_panel(s, out.row_mut(first_row + r * row_step), &widths);
        }
    }
    // Source rows, step `t - shift(j)` of each row's sequence, lie in
    // `[0, in_valid)` (the caller keeps them there).
    let op = Operands {
        a: &job.input[job.in_layout.index(b, t0 - shape.shift(j), 0)..],
        segment_stride: 0,
        segments: 1,
        run: c_in,
        row_step: in_row_step,
        w: &conv.weights[(panel * shape.kernel + j) * c_in * nr..][..c_in * nr],
    };
    accumulate::<S, M, NV>(s, &mut acc, op);
    for (r, acc_row) in acc.iter_mut().enumerate() {
        if WHOLE {
            let (b, t) = tile.at(t0, r);
            job.epilogue(s, b, t, panel, &widths, acc_row);
        }
        store_panel(s, out.row_mut(first_row + r * row_step), &widths, acc_row);
    }
}
