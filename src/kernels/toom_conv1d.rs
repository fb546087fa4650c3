//! Causal Conv1D by Toom-Cook: 5 multiplies where the direct conv does 9,
//! or 7 where it does 16.
//!
//! A causal conv with dilation `d` is `d` independent dilation-1 convs, one
//! per residue class `c` of the steps (`t = c + d t'`). In one class, cut
//! the input into blocks of `m` steps (3 or 4, [`ToomBlock`]) and the taps,
//! by lag `l` (tap `k-1-l` of PyTorch's layout reads step `t - l d`), into
//! chunks of `m` lags. Input block `p` times lag chunk `q` is a product of
//! two degree-`m-1` polynomials whose `2m-1` coefficients land on output
//! steps `m(p+q) .. m(p+q)+2m-1`. Toom-Cook evaluates both factors at
//! `2m-1` points, multiplies the values pointwise and interpolates back, so
//! each (block, chunk) pair costs `2m-1` matrix-vector products instead of
//! `m^2`.
//!
//! Summed over pairs, point `k` is itself a causal conv over blocks:
//! `R_k[n] = sum_q U_k[q] V_k[n - q]`, with `U_k` the chunks' weights and
//! `V_k` the input blocks evaluated at point `k`. So a layer runs as
//! 1. the input transform (`V`, one sequence per batch element and class),
//! 2. the point convs, on the direct kernel ([`conv1d`](super::conv1d)) and
//!    in one parallel call, skipping pairs outside the valid input as it
//!    does,
//! 3. the output transform, which interpolates each output step from the
//!    two blocks it falls in and applies bias, residual and activation at
//!    the one store.
//!
//! The blocks are coarser than single taps, so at the edges of the causal
//! window some multiplies are of padding zeros, and the transformed weights
//! are `(2m-1)/m` times the direct ones, read once per call: at batch 1 the
//! layer can become bound by reading them. [`ToomCost`] weighs both and the
//! network picks the algorithm per layer. The points (0, ±1, 2, inf for
//! m = 3; 0, ±1, ±2, 1/2, inf for m = 4) keep f32 rounding within a few
//! times the direct conv's (about 4e-7 and 1e-6 relative at IA-TCNN's sizes
//! against 2e-7).

use crate::error::{Error, Result};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::conv1d::{
    Conv1dArgs, Conv1dShape, PackedConv1d, SeqLayout, Store, check_call, check_weights, conv1d_each,
};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::{BlockMut, Blocks, OutputGrid, ThreadPool};
use crate::kernels::reference::conv1d::causal_conv1d_macs;
use crate::kernels::simd::Simd;
use crate::kernels::tile::{
    Activation, TiledKernel, activate, load_partial, padded_bias, run_on, store_partial,
};

/// Steps per input block (and lags per weight chunk) of a Toom-Cook layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ToomBlock {
    /// Blocks of 3: 5 products for 9.
    Three,
    /// Blocks of 4: 7 products for 16.
    Four,
}

/// An evaluation point of the block polynomials.
#[derive(Clone, Copy)]
enum Point {
    At(f64),
    /// The leading coefficient.
    Infinity,
}

/// The most products of any block size ([`ToomBlock::Four`]'s).
const MAX_POINTS: usize = 7;

impl ToomBlock {
    /// Steps per block.
    pub fn steps(self) -> usize {
        match self {
            ToomBlock::Three => 3,
            ToomBlock::Four => 4,
        }
    }

    /// Products per (block, chunk) pair: `2 * steps - 1`.
    pub fn points(self) -> usize {
        2 * self.steps() - 1
    }

    fn evaluation_points(self) -> &'static [Point] {
        use Point::{At, Infinity};
        match self {
            ToomBlock::Three => &[At(0.0), At(1.0), At(-1.0), At(2.0), Infinity],
            ToomBlock::Four => &[
                At(0.0),
                At(1.0),
                At(-1.0),
                At(2.0),
                At(-2.0),
                At(0.5),
                Infinity,
            ],
        }
    }

    /// `[point][power]`: a block `(a_0 .. a_{m-1})` as the polynomial
    /// `sum a_e x^e` at each point.
    fn evaluation(self) -> Vec<f32> {
        let m = self.steps();
        let mut table = Vec::with_capacity(self.points() * m);
        for point in self.evaluation_points() {
            table.extend((0..m).map(|e| match *point {
                Point::At(x) => x.powi(e as i32) as f32,
                Point::Infinity => f32::from(e + 1 == m),
            }));
        }
        table
    }

    /// `[coefficient][point]`: the inverse of the Vandermonde matrix of the
    /// points for products of degree `2m - 2`, by Gauss-Jordan in f64.
    fn interpolation(self) -> Vec<f32> {
        let n = self.points();
        let row = |point: &Point| -> Vec<f64> {
            (0..n)
                .map(|e| match *point {
                    Point::At(x) => x.powi(e as i32),
                    Point::Infinity => f64::from(u8::from(e + 1 == n)),
                })
                .collect()
        };
        // [V | I] -> [I | V^-1]
        let mut a: Vec<Vec<f64>> = self
            .evaluation_points()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut r = row(p);
                r.extend((0..n).map(|j| f64::from(u8::from(i == j))));
                r
            })
            .collect();
        for col in 0..n {
            let pivot = (col..n)
                .max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))
                .unwrap_or(col);
            a.swap(col, pivot);
            let p = a[col][col];
            a[col].iter_mut().for_each(|v| *v /= p);
            for r in 0..n {
                if r != col {
                    let f = a[r][col];
                    let pivot_row = a[col].clone();
                    a[r].iter_mut()
                        .zip(&pivot_row)
                        .for_each(|(v, pv)| *v -= f * pv);
                }
            }
        }
        a.iter()
            .flat_map(|r| r[n..].iter().map(|&v| v as f32))
            .collect()
    }
}

/// A conv layer's weights transformed and packed for the Toom-Cook path.
#[derive(Clone, Debug)]
pub struct PackedToomConv1d {
    shape: Conv1dShape,
    block: ToomBlock,
    isa: Isa,
    /// Point `k`'s conv over blocks: `kernel = chunks`, dilation 1, no bias.
    points: Vec<PackedConv1d>,
    /// `[point][power]`, see [`ToomBlock::evaluation`].
    evaluation: Vec<f32>,
    /// `[coefficient][point]`, see [`ToomBlock::interpolation`].
    interpolation: Vec<f32>,
    /// The layer's bias, zero-padded to whole vectors.
    bias: AlignedBuffer,
}

impl PackedToomConv1d {
    /// Transforms and packs PyTorch Conv1d weights `[c_out, c_in, kernel]`
    /// and `bias [c_out]` for `isa`, in blocks of `block`.
    pub fn pack(
        isa: Isa,
        shape: Conv1dShape,
        block: ToomBlock,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<Self> {
        let isa = isa.require()?;
        check_weights(shape, weight, bias)?;
        let Conv1dShape {
            c_in,
            c_out,
            kernel,
            ..
        } = shape;
        let m = block.steps();
        let chunks = kernel.div_ceil(m);
        let inner = Conv1dShape {
            c_in,
            c_out,
            kernel: chunks,
            dilation: 1,
        };
        // Lag `l` of filter (o, i), zero past the kernel.
        let lag = |o: usize, i: usize, l: usize| {
            if l < kernel {
                weight[(o * c_in + i) * kernel + kernel - 1 - l]
            } else {
                0.0
            }
        };
        let evaluation = block.evaluation();
        let zero_bias = vec![0.0; c_out];
        let mut transformed = vec![0.0f32; c_out * c_in * chunks];
        let mut points = Vec::with_capacity(block.points());
        for at in evaluation.chunks_exact(m) {
            for o in 0..c_out {
                for i in 0..c_in {
                    for q in 0..chunks {
                        let u: f32 = (0..m).map(|e| at[e] * lag(o, i, m * q + e)).sum();
                        // Inner tap `chunks - 1 - q` reads `q` blocks back.
                        transformed[(o * c_in + i) * chunks + chunks - 1 - q] = u;
                    }
                }
            }
            points.push(PackedConv1d::pack(isa, inner, &transformed, &zero_bias)?);
        }
        Ok(PackedToomConv1d {
            shape,
            block,
            isa,
            points,
            evaluation,
            interpolation: block.interpolation(),
            bias: padded_bias(Some(bias), c_out.div_ceil(16), 16),
        })
    }

    /// The layer's shape.
    pub fn shape(&self) -> Conv1dShape {
        self.shape
    }

    /// Steps per block.
    pub fn block(&self) -> ToomBlock {
        self.block
    }

    /// The path the weights were packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Scratch for any call of this layer on up to `batch` sequences of
    /// `len` steps.
    pub fn scratch(&self, batch: usize, len: usize) -> ToomScratch {
        let g = Geometry::new(self.shape, self.block, len, 0, len);
        let sequences = batch * g.classes;
        let points = self.block.points();
        ToomScratch {
            blocks: AlignedBuffer::zeros(points * sequences * g.in_len * self.shape.c_in),
            products: AlignedBuffer::zeros(points * sequences * g.out_len() * self.shape.c_out),
        }
    }
}

/// The transformed input and the point convs' outputs of one call.
#[derive(Debug, Default)]
pub struct ToomScratch {
    blocks: AlignedBuffer,
    products: AlignedBuffer,
}

impl ToomScratch {
    /// Scratch big enough for both `self` and `other`.
    pub fn max(self, other: ToomScratch) -> ToomScratch {
        let bigger = |a: AlignedBuffer, b: AlignedBuffer| if a.len() >= b.len() { a } else { b };
        ToomScratch {
            blocks: bigger(self.blocks, other.blocks),
            products: bigger(self.products, other.products),
        }
    }
}

/// What one sequence of a conv call costs an algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvCost {
    /// Multiply-adds.
    pub macs: u64,
    /// All packed weights (f32 values). A call reads them once whatever
    /// the batch, less the taps or chunks live for no computed step.
    pub weights: u64,
    /// Values the Toom-Cook transforms write per sequence (the input blocks
    /// at every point, then the products the output transform reads back);
    /// 0 for the direct conv.
    pub transformed: u64,
}

/// What one transformed value costs, in multiply-adds' time: its share of
/// the input and output transforms and the round trip of the blocks and
/// products through the cache.
const TRANSFORMED_VALUE_MACS: u64 = 40;

impl ConvCost {
    /// Estimated cycles of one core for a call on `sequences` sequences:
    /// one 16-lane FMA per cycle (AVX-512 on two 256-bit pipes, or two AVX2
    /// FMAs) for the multiply-adds and the transformed values, plus the
    /// weights, read once a call, at 64 bytes a cycle. Fitted on AVX2 (AMD
    /// EPYC, `inspect --calibrate` of IA-TCNN xy at 1 and 64 windows, pose
    /// at 1, the shipped agent frame at 30 agents, 1 thread: it orders the
    /// three algorithms of all 12 layers as measured, the near-ties within
    /// 5%) and consistent with the earlier fit at batch 1 on Zen 4 except
    /// pose's last layer (Toom-Cook 3 there, a tie here; see
    /// `toom_cost_counts_live_block_pairs`).
    pub fn cycles(&self, sequences: usize) -> u64 {
        let per_sequence = self.macs + TRANSFORMED_VALUE_MACS * self.transformed;
        (sequences.max(1) as u64 * per_sequence + self.weights) / 16
    }
}

/// The direct and both Toom-Cook costs of one call, so a network can choose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ToomCost {
    /// Live taps times `c_in * c_out`.
    pub direct: ConvCost,
    /// Blocks of 3: live (block, chunk) pairs times 5 points times
    /// `c_in * c_out`.
    pub three: ConvCost,
    /// Blocks of 4: likewise with 7 points.
    pub four: ConvCost,
}

impl ToomCost {
    /// Costs of computing steps `[out_start, len)` of a `len`-step sequence
    /// whose steps from `in_valid` on are zero.
    pub fn of(shape: Conv1dShape, len: usize, in_valid: usize, out_start: usize) -> ToomCost {
        let mac = (shape.c_in * shape.c_out) as u64;
        // Live taps of steps [out_start, len): those of [0, len) less those
        // of [0, out_start).
        let direct = causal_conv1d_macs(shape, len, in_valid)
            - causal_conv1d_macs(shape, out_start.min(len), in_valid);
        let toom = |block: ToomBlock| {
            let g = Geometry::new(shape, block, in_valid, out_start, len);
            let chunks = shape.kernel.div_ceil(block.steps());
            let pairs: usize = (g.n_lo..g.n_hi)
                .map(|n| {
                    (0..chunks)
                        .filter(|&q| q <= n && n - q < g.blocks_valid)
                        .count()
                })
                .sum();
            let points = block.points() * g.classes;
            ConvCost {
                macs: (points * pairs) as u64 * mac,
                weights: (block.points() * chunks) as u64 * mac,
                transformed: (points * (g.in_len * shape.c_in + g.out_len() * shape.c_out)) as u64,
            }
        };
        ToomCost {
            direct: ConvCost {
                macs: direct,
                weights: shape.kernel as u64 * mac,
                transformed: 0,
            },
            three: toom(ToomBlock::Three),
            four: toom(ToomBlock::Four),
        }
    }

    /// The multiply-adds of the direct conv (`None`) or of Toom-Cook in
    /// blocks of `block`.
    pub fn macs(&self, block: Option<ToomBlock>) -> u64 {
        match block {
            None => self.direct.macs,
            Some(ToomBlock::Three) => self.three.macs,
            Some(ToomBlock::Four) => self.four.macs,
        }
    }

    /// The block size to run by Toom-Cook on `sequences` sequences a call,
    /// if either is estimated at least 10% faster than the direct conv
    /// ([`ConvCost::cycles`]) and does fewer multiply-adds. More sequences
    /// spread the weights' reading over more products, and multiply the
    /// transforms.
    pub fn choice(&self, sequences: usize) -> Option<ToomBlock> {
        let (block, cost) = [(ToomBlock::Three, self.three), (ToomBlock::Four, self.four)]
            .into_iter()
            .min_by_key(|(_, c)| c.cycles(sequences))?;
        let faster = cost.cycles(sequences) * 110 <= self.direct.cycles(sequences) * 100;
        (faster && cost.macs < self.direct.macs).then_some(block)
    }
}

/// Block geometry of one call, the same for every class: the longest
/// class sets the number of blocks.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    /// Residue classes (the dilation).
    classes: usize,
    /// Input blocks holding valid steps.
    blocks_valid: usize,
    /// Output blocks `[n_lo, n_hi)` that reach a computed step.
    n_lo: usize,
    n_hi: usize,
    /// Blocks per transformed input sequence (at least `n_hi`, as the
    /// direct kernel's output steps must lie inside its input).
    in_len: usize,
}

impl Geometry {
    fn new(
        shape: Conv1dShape,
        block: ToomBlock,
        in_valid: usize,
        out_start: usize,
        out_end: usize,
    ) -> Self {
        let (d, m) = (shape.dilation, block.steps());
        let class_steps = |c: usize, steps: usize| steps.saturating_sub(c).div_ceil(d);
        let blocks_valid = class_steps(0, in_valid).div_ceil(m);
        // Class steps to compute: class c holds conv steps c + d t'.
        let lo = (0..d).map(|c| class_steps(c, out_start)).min().unwrap_or(0);
        let hi = class_steps(0, out_end);
        // Block n writes class steps [m n, m n + 2m - 1).
        let n_lo = lo.saturating_sub(block.points() - 1).div_ceil(m);
        let n_hi = hi.div_ceil(m).max(n_lo);
        Geometry {
            classes: d,
            blocks_valid,
            n_lo,
            n_hi,
            in_len: n_hi.max(blocks_valid).max(1),
        }
    }

    fn out_len(&self) -> usize {
        self.n_hi - self.n_lo
    }
}

/// Runs `conv` on `args` (the same call as [`conv1d`](super::conv1d::conv1d))
/// through `scratch`, spread over `pool`.
pub fn toom_conv1d(
    pool: &ThreadPool,
    conv: &PackedToomConv1d,
    args: Conv1dArgs<'_>,
    scratch: &mut ToomScratch,
) -> Result<()> {
    let shape = conv.shape;
    check_call(shape, &args)?;
    let batch = args.in_layout.batch;
    // No sequences (an agent-frame batch of empty windows): nothing to do,
    // and the point convs' per-sequence buffers below would be empty.
    if batch == 0 {
        return Ok(());
    }
    let out_end = args.out_start + args.out_layout.len;
    let g = Geometry::new(shape, conv.block, args.in_valid, args.out_start, out_end);
    let sequences = batch * g.classes;
    let points = conv.block.points();
    let blocks_layout = SeqLayout::dense(sequences, g.in_len, shape.c_in);
    let products_layout = SeqLayout::dense(sequences, g.out_len(), shape.c_out);
    let (per_blocks, per_products) = (blocks_layout.buffer_len(), products_layout.buffer_len());
    if scratch.blocks.len() < points * per_blocks || scratch.products.len() < points * per_products
    {
        return Err(Error::invalid(
            "conv1d",
            "Toom-Cook scratch too small for this call (make it with `scratch` for this batch and length)",
        ));
    }

    let input_job = InputTransform {
        input: args.input,
        in_layout: args.in_layout,
        in_valid: args.in_valid,
        dilation: shape.dilation,
        steps: conv.block.steps(),
        evaluation: &conv.evaluation,
        blocks_valid: g.blocks_valid,
    };
    let blocks = &mut scratch.blocks[..points * per_blocks];
    match conv.block {
        ToomBlock::Three => input_job.run::<5>(pool, conv.isa, blocks, blocks_layout)?,
        ToomBlock::Four => input_job.run::<7>(pool, conv.isa, blocks, blocks_layout)?,
    }

    let point_convs = PointConvs {
        convs: &conv.points,
        blocks: &scratch.blocks[..points * per_blocks],
        blocks_layout,
        blocks_valid: g.blocks_valid,
        products: &mut scratch.products[..points * per_products],
        products_layout,
        n_lo: g.n_lo,
    };
    match conv.block {
        ToomBlock::Three => point_convs.run::<5>(pool)?,
        ToomBlock::Four => point_convs.run::<7>(pool)?,
    }

    let (out, output) = Store::of(args);
    let output_job = OutputTransform {
        products: &scratch.products[..points * per_products],
        products_layout,
        per_point: per_products,
        n_lo: g.n_lo,
        dilation: shape.dilation,
        steps: conv.block.steps(),
        interpolation: &conv.interpolation,
        bias: &conv.bias,
        out,
    };
    let mut output = OutputGrid::new(output, Blocks::seq_rows(out.layout, out.layout.len));
    pool.run_grid([&mut output], &|item, [row]| {
        run_on(conv.isa, &output_job, item, row)
    })
}

/// The point convs of one call, over the transformed input.
struct PointConvs<'a> {
    convs: &'a [PackedConv1d],
    /// `[point][sequence * classes + class][block][c_in]`.
    blocks: &'a [f32],
    blocks_layout: SeqLayout,
    blocks_valid: usize,
    /// `[point][sequence * classes + class][block - n_lo][c_out]`.
    products: &'a mut [f32],
    products_layout: SeqLayout,
    n_lo: usize,
}

impl PointConvs<'_> {
    /// Runs the `N` point convs in one parallel call.
    fn run<const N: usize>(self, pool: &ThreadPool) -> Result<()> {
        let per_blocks = self.blocks_layout.buffer_len();
        let mut outputs = self
            .products
            .chunks_exact_mut(self.products_layout.buffer_len());
        let calls: [_; N] = std::array::from_fn(|k| {
            (
                &self.convs[k],
                Conv1dArgs {
                    input: &self.blocks[k * per_blocks..(k + 1) * per_blocks],
                    in_layout: self.blocks_layout,
                    in_valid: self.blocks_valid,
                    output: outputs.next().unwrap_or_default(),
                    out_layout: self.products_layout,
                    out_start: self.n_lo,
                    residual: None,
                    activation: Activation::None,
                },
            )
        });
        conv1d_each(pool, calls)
    }
}

/// The input transform: one item per (sequence, class, block).
struct InputTransform<'a> {
    input: &'a [f32],
    in_layout: SeqLayout,
    in_valid: usize,
    dilation: usize,
    steps: usize,
    evaluation: &'a [f32],
    blocks_valid: usize,
}

impl InputTransform<'_> {
    /// Writes the transformed blocks of the `N` points into `blocks`
    /// (`[point][sequence * classes + class][block][c_in]`, each point laid
    /// out by `layout`).
    fn run<const N: usize>(
        &self,
        pool: &ThreadPool,
        isa: Isa,
        blocks: &mut [f32],
        layout: SeqLayout,
    ) -> Result<()> {
        let mut points = blocks.chunks_exact_mut(layout.buffer_len());
        let mut grids: [OutputGrid<'_>; N] = std::array::from_fn(|_| {
            let point = points.next().unwrap_or_default();
            OutputGrid::new(point, Blocks::seq_rows(layout, self.blocks_valid))
        });
        pool.run_grid(grids.each_mut(), &|item, rows| {
            run_on(isa, &Points::<N>(self), item, rows)
        })
    }
}

/// The input transform of `N` points: an item writes one block's row of
/// each point.
struct Points<'j, 'a, const N: usize>(&'j InputTransform<'a>);

impl<const N: usize> TiledKernel for Points<'_, '_, N> {
    /// The item's row of each point's blocks.
    type Out<'b> = [BlockMut<'b>; N];

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut rows: [BlockMut<'_>; N],
    ) {
        let job = self.0;
        let (seq, p) = (item / job.blocks_valid, item % job.blocks_valid);
        let (b, class) = (seq / job.dilation, seq % job.dilation);
        let (c_in, m) = (job.in_layout.channels, job.steps);
        // The block's rows in the input, or None past the valid input.
        let sources: [Option<&[f32]>; 4] = std::array::from_fn(|e| {
            let t = class + job.dilation * (m * p + e);
            (e < m && t < job.in_valid).then(|| &job.input[job.in_layout.row(b, t)])
        });
        let mut rows = rows.each_mut().map(|row| row.row_mut(0));
        for col in (0..c_in).step_by(S::LANES) {
            let width = (c_in - col).min(S::LANES);
            let a = sources.map(|row| match row {
                Some(row) => load_partial(s, &row[col..], width),
                None => s.splat(0.0),
            });
            for (at, row) in job.evaluation.chunks_exact(m).zip(rows.iter_mut()) {
                let mut v = s.mul(s.splat(at[0]), a[0]);
                for e in 1..m {
                    v = s.mul_add(s.splat(at[e]), a[e], v);
                }
                store_partial(s, &mut row[col..], v, width);
            }
        }
    }
}

/// The output transform: one item per output step of one sequence.
struct OutputTransform<'a> {
    /// `[point][sequence * classes + class][block - n_lo][c_out]`.
    products: &'a [f32],
    products_layout: SeqLayout,
    per_point: usize,
    n_lo: usize,
    dilation: usize,
    steps: usize,
    interpolation: &'a [f32],
    /// `c_out` rounded up to 16 values.
    bias: &'a [f32],
    out: Store<'a>,
}

impl TiledKernel for OutputTransform<'_> {
    /// The item's output row.
    type Out<'b> = BlockMut<'b>;

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut out: BlockMut<'_>,
    ) {
        let rows = self.out.layout.len;
        let (b, r) = (item / rows, item % rows);
        let t = self.out.start + r;
        let (class, step) = (t % self.dilation, t / self.dilation);
        let seq = b * self.dilation + class;
        let (m, points) = (self.steps, 2 * self.steps - 1);
        // Step `m n + e` of the class takes coefficient e of block n and,
        // for e < m - 1, coefficient e + m of block n - 1.
        let (n, e) = (step / m, step % m);
        let here = Some((self.products_layout.index(seq, n - self.n_lo, 0), e));
        let before = (e + m < points && n > self.n_lo)
            .then(|| (self.products_layout.index(seq, n - 1 - self.n_lo, 0), e + m));
        let c_out = self.out.layout.channels;
        // The products this step interpolates, each cut to its `c_out`
        // values once, with their weights: blocks `n` and `n - 1` (when
        // used) lie in `[n_lo, n_hi)` of sequence `seq`, inside each
        // point's products.
        let mut terms: [(f32, &[f32]); 2 * MAX_POINTS] = [(0.0, &[]); 2 * MAX_POINTS];
        let mut used = 0;
        for (at, coef) in [here, before].into_iter().flatten() {
            let weights = &self.interpolation[coef * points..(coef + 1) * points];
            for (k, &w) in weights.iter().enumerate() {
                if w != 0.0 {
                    terms[used] = (w, &self.products[k * self.per_point + at..][..c_out]);
                    used += 1;
                }
            }
        }
        let terms = &terms[..used];
        let residual = self
            .out
            .residual
            .map(|(res, layout)| &res[layout.index(b, t, 0)..][..c_out]);
        let row = &mut out.row_mut(0)[..c_out];
        for col in (0..c_out).step_by(S::LANES) {
            let width = (c_out - col).min(S::LANES);
            let dst = &mut row[col..];
            let mut y = s.load_slice(&self.bias[col..]);
            for &(w, p) in terms {
                y = s.mul_add(s.splat(w), load_partial(s, &p[col..], width), y);
            }
            if let Some(res) = residual {
                y = s.add(y, load_partial(s, &res[col..], width));
            }
            store_partial(s, dst, activate(s, self.out.activation, y), width);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_inverts_evaluation() {
        // Multiplying two random blocks through the points and back gives
        // their polynomial product.
        for block in [ToomBlock::Three, ToomBlock::Four] {
            let (m, n) = (block.steps(), block.points());
            let (e, i) = (block.evaluation(), block.interpolation());
            let a: Vec<f32> = (0..m).map(|k| 0.3 + k as f32).collect();
            let b: Vec<f32> = (0..m).map(|k| 1.0 - 0.7 * k as f32).collect();
            let mut want = vec![0.0f32; n];
            for (x, &ax) in a.iter().enumerate() {
                for (y, &by) in b.iter().enumerate() {
                    want[x + y] += ax * by;
                }
            }
            let at = |v: &[f32], k: usize| -> f32 { (0..m).map(|p| e[k * m + p] * v[p]).sum() };
            let values: Vec<f32> = (0..n).map(|k| at(&a, k) * at(&b, k)).collect();
            for (c, &w) in want.iter().enumerate() {
                let got: f32 = (0..n).map(|k| i[c * n + k] * values[k]).sum();
                assert!(
                    (got - w).abs() < 1e-4,
                    "{block:?} coefficient {c}: {got} vs {w}"
                );
            }
        }
    }
}
