//! Causal Conv1D by Toom-Cook: 5 multiplies where the direct conv does 9.
//!
//! A causal conv with dilation `d` is `d` independent dilation-1 convs, one
//! per residue class `c` of the steps (`t = c + d t'`). In one class, cut
//! the input into blocks of 3 steps and the taps, by lag `l` (tap `k-1-l` of
//! PyTorch's layout reads step `t - l d`), into chunks of 3 lags. Input block
//! `p` times lag chunk `q` is a product of two degree-2 polynomials whose
//! 5 coefficients land on output steps `3(p+q) .. 3(p+q)+5`. Toom-Cook
//! evaluates both factors at the points `0, 1, -1, 2, inf`, multiplies the
//! 5 values pointwise and interpolates back, so each (block, chunk) pair
//! costs 5 matrix-vector products instead of 9.
//!
//! Summed over pairs, point `k` is itself a causal conv over blocks:
//! `R_k[n] = sum_q U_k[q] V_k[n - q]`, with `U_k` the chunks' weights and
//! `V_k` the input blocks evaluated at point `k`. So a layer runs as
//! 1. the input transform (`V`, one sequence per batch element and class),
//! 2. the 5 point convs, on the direct kernel ([`conv1d`](super::conv1d)) and
//!    in one parallel call, skipping pairs outside the valid input as it
//!    does,
//! 3. the output transform, which interpolates each output step from the
//!    two blocks it falls in and applies bias, residual and activation at
//!    the one store.
//!
//! The blocks are coarser than single taps, so at the edges of the causal
//! window some multiplies are of padding zeros; [`ToomCost`] counts both
//! ways and the network picks this path per layer only where it pays
//! (IA-TCNN pose's three layers, xy's first). The transformed weights are
//! 5/3 the size of the direct ones. Points and interpolation keep f32
//! rounding within a few units of the direct conv's (about 4e-7 relative at
//! IA-TCNN's sizes against 2e-7 direct).

use crate::error::{Error, Result};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::conv1d::{
    Conv1dArgs, Conv1dShape, PackedConv1d, SeqLayout, check_call, conv1d_each,
};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::{SendPtr, ThreadPool};
use crate::kernels::simd::Simd;
use crate::kernels::tile::{
    Activation, TiledKernel, activate, load_partial, padded_bias, run_on, store_partial,
};

/// Steps per input block and lags per weight chunk.
const BLOCK: usize = 3;
/// Evaluation points of a block product (`2 * BLOCK - 1`).
const POINTS: usize = 5;

/// A block `(a0, a1, a2)` as the polynomial `a0 + a1 x + a2 x^2` at
/// `x = 0, 1, -1, 2, inf`.
const EVALUATE: [[f32; BLOCK]; POINTS] = [
    [1.0, 0.0, 0.0],
    [1.0, 1.0, 1.0],
    [1.0, -1.0, 1.0],
    [1.0, 2.0, 4.0],
    [0.0, 0.0, 1.0],
];

/// Coefficient `e` of a degree-4 product from its values at the points:
/// the inverse of the Vandermonde matrix of `0, 1, -1, 2, inf`.
const INTERPOLATE: [[f32; POINTS]; POINTS] = [
    [1.0, 0.0, 0.0, 0.0, 0.0],
    [-0.5, 1.0, -1.0 / 3.0, -1.0 / 6.0, 2.0],
    [-1.0, 0.5, 0.5, 0.0, -1.0],
    [0.5, -0.5, -1.0 / 6.0, 1.0 / 6.0, -2.0],
    [0.0, 0.0, 0.0, 0.0, 1.0],
];

/// A conv layer's weights transformed and packed for the Toom-Cook path.
#[derive(Clone, Debug)]
pub struct PackedToomConv1d {
    shape: Conv1dShape,
    isa: Isa,
    /// Point `k`'s conv over blocks: `kernel = chunks`, dilation 1, no bias.
    points: [PackedConv1d; POINTS],
    /// The layer's bias, zero-padded to whole vectors.
    bias: AlignedBuffer,
}

impl PackedToomConv1d {
    /// Transforms and packs PyTorch Conv1d weights `[c_out, c_in, kernel]`
    /// and `bias [c_out]` for `isa`.
    pub fn pack(isa: Isa, shape: Conv1dShape, weight: &[f32], bias: &[f32]) -> Result<Self> {
        let isa = isa.require()?;
        let Conv1dShape {
            c_in,
            c_out,
            kernel,
            ..
        } = shape;
        if c_in == 0 || c_out == 0 || kernel == 0 || shape.dilation == 0 {
            return Err(Error::invalid(
                "conv1d",
                format!("degenerate shape {shape:?}"),
            ));
        }
        if weight.len() != c_out * c_in * kernel || bias.len() != c_out {
            return Err(Error::invalid(
                "conv1d",
                format!(
                    "weight has {} values and bias {}, shape {shape:?} needs {} and {c_out}",
                    weight.len(),
                    bias.len(),
                    c_out * c_in * kernel
                ),
            ));
        }
        let chunks = kernel.div_ceil(BLOCK);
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
        let zero_bias = vec![0.0; c_out];
        let mut transformed = vec![0.0f32; c_out * c_in * chunks];
        let mut point = |k: usize| {
            for o in 0..c_out {
                for i in 0..c_in {
                    for q in 0..chunks {
                        let u: f32 = (0..BLOCK)
                            .map(|e| EVALUATE[k][e] * lag(o, i, BLOCK * q + e))
                            .sum();
                        // Inner tap `chunks - 1 - q` reads `q` blocks back.
                        transformed[(o * c_in + i) * chunks + chunks - 1 - q] = u;
                    }
                }
            }
            PackedConv1d::pack(isa, inner, &transformed, &zero_bias)
        };
        let points = [point(0)?, point(1)?, point(2)?, point(3)?, point(4)?];
        Ok(PackedToomConv1d {
            shape,
            isa,
            points,
            bias: padded_bias(Some(bias), c_out.div_ceil(16), 16),
        })
    }

    /// The layer's shape.
    pub fn shape(&self) -> Conv1dShape {
        self.shape
    }

    /// The path the weights were packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Scratch for any call of this layer on up to `batch` sequences of
    /// `len` steps.
    pub fn scratch(&self, batch: usize, len: usize) -> ToomScratch {
        let g = Geometry::new(self.shape, len, 0, len);
        let sequences = batch * g.classes;
        ToomScratch {
            blocks: AlignedBuffer::zeros(POINTS * sequences * g.in_len * self.shape.c_in),
            products: AlignedBuffer::zeros(POINTS * sequences * g.out_len() * self.shape.c_out),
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

/// Multiply-adds per sequence of the direct and the Toom-Cook path for one
/// call, so a network can choose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ToomCost {
    /// Live taps of the direct conv times `c_in * c_out`.
    pub direct: u64,
    /// The 5 point convs' live (block, chunk) pairs times `c_in * c_out`.
    pub toom: u64,
}

impl ToomCost {
    /// Costs of computing steps `[out_start, out_end)` of a `len`-step
    /// sequence whose steps from `in_valid` on are zero.
    pub fn of(shape: Conv1dShape, len: usize, in_valid: usize, out_start: usize) -> ToomCost {
        let mac = (shape.c_in * shape.c_out) as u64;
        let g = Geometry::new(shape, in_valid, out_start, len);
        let chunks = shape.kernel.div_ceil(BLOCK);
        let pairs: usize = (g.n_lo..g.n_hi)
            .map(|n| {
                (0..chunks)
                    .filter(|&q| q <= n && n - q < g.blocks_valid)
                    .count()
            })
            .sum();
        let direct: usize = (out_start..len)
            .map(|t| {
                (0..shape.kernel)
                    .filter(|&j| {
                        let shift = shape.shift(j);
                        shift <= t && t - shift < in_valid
                    })
                    .count()
            })
            .sum();
        ToomCost {
            direct: direct as u64 * mac,
            toom: (POINTS * g.classes * pairs) as u64 * mac,
        }
    }

    /// Whether Toom-Cook is worth its transforms and its shorter row tiles:
    /// at least 15% fewer multiply-adds.
    pub fn prefers_toom(&self) -> bool {
        self.toom * 115 <= self.direct * 100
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
    fn new(shape: Conv1dShape, in_valid: usize, out_start: usize, out_end: usize) -> Self {
        let d = shape.dilation;
        let class_steps = |c: usize, steps: usize| steps.saturating_sub(c).div_ceil(d);
        let blocks_valid = class_steps(0, in_valid).div_ceil(BLOCK);
        // Class steps to compute: class c holds conv steps c + d t'.
        let lo = (0..d).map(|c| class_steps(c, out_start)).min().unwrap_or(0);
        let hi = class_steps(0, out_end);
        // Block n writes class steps [3n, 3n + 5).
        let n_lo = lo.saturating_sub(POINTS - 1).div_ceil(BLOCK);
        let n_hi = hi.div_ceil(BLOCK).max(n_lo);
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
    let out_end = args.out_start + args.out_layout.len;
    let g = Geometry::new(shape, args.in_valid, args.out_start, out_end);
    let sequences = batch * g.classes;
    let blocks_layout = SeqLayout::dense(sequences, g.in_len, shape.c_in);
    let products_layout = SeqLayout::dense(sequences, g.out_len(), shape.c_out);
    let (per_blocks, per_products) = (blocks_layout.buffer_len(), products_layout.buffer_len());
    if scratch.blocks.len() < POINTS * per_blocks || scratch.products.len() < POINTS * per_products
    {
        return Err(Error::invalid(
            "conv1d",
            "Toom-Cook scratch too small for this call (make it with `scratch` for this batch and length)",
        ));
    }

    let input_job = InputTransform {
        input: args.input.as_ptr(),
        in_layout: args.in_layout,
        in_valid: args.in_valid,
        dilation: shape.dilation,
        blocks: SendPtr(scratch.blocks.as_mut_ptr()),
        blocks_layout,
        per_point: per_blocks,
        blocks_valid: g.blocks_valid,
    };
    pool.run(sequences * g.blocks_valid, &|item| {
        run_on(conv.isa, &input_job, item)
    });

    let blocks = &scratch.blocks[..POINTS * per_blocks];
    let mut outputs = scratch.products[..POINTS * per_products].chunks_exact_mut(per_products);
    let calls: [_; POINTS] = std::array::from_fn(|k| {
        let output = outputs.next().unwrap_or_default();
        (
            &conv.points[k],
            Conv1dArgs {
                input: &blocks[k * per_blocks..(k + 1) * per_blocks],
                in_layout: blocks_layout,
                in_valid: g.blocks_valid,
                output,
                out_layout: products_layout,
                out_start: g.n_lo,
                residual: None,
                activation: Activation::None,
            },
        )
    });
    conv1d_each(pool, calls)?;

    let output_job = OutputTransform {
        products: scratch.products.as_ptr(),
        products_layout,
        per_point: per_products,
        n_lo: g.n_lo,
        dilation: shape.dilation,
        bias: conv.bias.as_ptr(),
        output: SendPtr(args.output.as_mut_ptr()),
        out_layout: args.out_layout,
        out_start: args.out_start,
        residual: args.residual.map(|(r, l)| (r.as_ptr(), l)),
        activation: args.activation,
    };
    pool.run(batch * args.out_layout.len, &|item| {
        run_on(conv.isa, &output_job, item)
    });
    Ok(())
}

/// The input transform: one item per (sequence, class, block).
struct InputTransform {
    input: *const f32,
    in_layout: SeqLayout,
    in_valid: usize,
    dilation: usize,
    /// `[point][sequence * classes + class][block][c_in]`.
    blocks: SendPtr,
    blocks_layout: SeqLayout,
    per_point: usize,
    blocks_valid: usize,
}

// SAFETY: the pointers come from slices borrowed for the whole
// `toom_conv1d` call, checked against their layouts; items write disjoint
// blocks.
unsafe impl Sync for InputTransform {}

impl TiledKernel for InputTransform {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let (seq, p) = (item / self.blocks_valid, item % self.blocks_valid);
        let (b, class) = (seq / self.dilation, seq % self.dilation);
        let c_in = self.in_layout.channels;
        // Steps of the block in the conv's time, or None past the valid input.
        let step = |e: usize| {
            let t = class + self.dilation * (BLOCK * p + e);
            (t < self.in_valid).then(|| self.in_layout.index(b, t, 0))
        };
        let rows = [step(0), step(1), step(2)];
        let dst = self.blocks_layout.index(seq, p, 0);
        for col in (0..c_in).step_by(S::LANES) {
            let width = (c_in - col).min(S::LANES);
            let a = rows.map(|row| match row {
                // SAFETY: `row` indexes a step below `in_valid` of sequence
                // `b`, inside the input layout `check_call` verified.
                Some(at) => unsafe { load_partial(s, self.input.add(at + col), width) },
                None => s.splat(0.0),
            });
            for (k, weights) in EVALUATE.iter().enumerate() {
                let mut v = s.mul(s.splat(weights[0]), a[0]);
                v = s.mul_add(s.splat(weights[1]), a[1], v);
                v = s.mul_add(s.splat(weights[2]), a[2], v);
                // SAFETY: the scratch holds `POINTS * per_point` values
                // (checked by the caller) and `dst + col + width` is inside
                // one point's layout.
                unsafe {
                    store_partial(
                        s,
                        self.blocks.0.add(k * self.per_point + dst + col),
                        v,
                        width,
                    )
                };
            }
        }
    }
}

/// The output transform: one item per output step of one sequence.
struct OutputTransform {
    /// `[point][sequence * classes + class][block - n_lo][c_out]`.
    products: *const f32,
    products_layout: SeqLayout,
    per_point: usize,
    n_lo: usize,
    dilation: usize,
    bias: *const f32,
    output: SendPtr,
    out_layout: SeqLayout,
    out_start: usize,
    residual: Option<(*const f32, SeqLayout)>,
    activation: Activation,
}

// SAFETY: as for `InputTransform`; each item writes one output row.
unsafe impl Sync for OutputTransform {}

impl TiledKernel for OutputTransform {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let rows = self.out_layout.len;
        let (b, r) = (item / rows, item % rows);
        let t = self.out_start + r;
        let (class, step) = (t % self.dilation, t / self.dilation);
        let seq = b * self.dilation + class;
        // Step `3n + e` of the class takes coefficient e of block n and, for
        // e < 2, coefficient e + 3 of block n - 1.
        let (n, e) = (step / BLOCK, step % BLOCK);
        let here = Some((self.products_layout.index(seq, n - self.n_lo, 0), e));
        let before = (e + BLOCK < POINTS && n > self.n_lo).then(|| {
            (
                self.products_layout.index(seq, n - 1 - self.n_lo, 0),
                e + BLOCK,
            )
        });
        let c_out = self.out_layout.channels;
        for col in (0..c_out).step_by(S::LANES) {
            let width = (c_out - col).min(S::LANES);
            // SAFETY: the bias holds `c_out` rounded up to 16 values.
            let mut y = unsafe { s.load(self.bias.add(col)) };
            for (at, coef) in [here, before].into_iter().flatten() {
                for (k, &w) in INTERPOLATE[coef].iter().enumerate() {
                    if w != 0.0 {
                        // SAFETY: blocks `n` and `n - 1` (when used) lie in
                        // `[n_lo, n_hi)` of sequence `seq`, inside point
                        // `k`'s products (the geometry covers every
                        // computed step).
                        let p = unsafe {
                            load_partial(s, self.products.add(k * self.per_point + at + col), width)
                        };
                        y = s.mul_add(s.splat(w), p, y);
                    }
                }
            }
            if let Some((res, layout)) = self.residual {
                // SAFETY: `check_call` verified the residual covers step `t`.
                y = s.add(y, unsafe {
                    load_partial(s, res.add(layout.index(b, t, col)), width)
                });
            }
            let y = activate(s, self.activation, y);
            // SAFETY: row `r` of sequence `b` is inside the output layout
            // `check_call` verified, written by this item alone.
            unsafe {
                store_partial(
                    s,
                    self.output.0.add(self.out_layout.index(b, r, col)),
                    y,
                    width,
                )
            };
        }
    }
}
