//! NHWC Conv2D as an implicit GEMM: 1x1 (any stride), 3x3 and the 7x7 stem.
//!
//! An output tile is `M` neighbouring pixels of one output row by `NR`
//! output channels. In NHWC the `kw * c_in` inputs one kernel row of one
//! output pixel needs are contiguous, so a tile accumulates over `kh`
//! segments of `kw * c_in` values with no im2col buffer, the pixels of the
//! tile `stride * c_in` apart. Weights are packed at load time into panels
//! `[panel][ky][kx][c_in][NR]`.
//!
//! Inputs carry a zero border of at least the conv's padding
//! ([`ImageLayout::border`]), written once at allocation and never touched,
//! so the inner loop has no bounds branches. Bias (folded batch norm) and the
//! activation are applied at store time, and a kernel can also return the
//! per-row channel sums of its output, which squeeze-excitation pools.

use std::ops::Range;

use crate::error::{Error, Problems, Result};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::isa::Isa;
pub use crate::kernels::layout::ImageLayout;
use crate::kernels::parallel::{BlockMut, Blocks, OutputGrid, ThreadPool};
use crate::kernels::simd::Simd;
use crate::kernels::tile::{
    Activation, Operands, RowTiles, TiledKernel, accumulate, activate, load_panel, padded_bias,
    panel_width, panel_widths, prefetch_for_write, run_on, store_panel, store_partial, tile_of,
    with_rows,
};

/// Shape of one NHWC convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride, both axes.
    pub stride: usize,
    /// Zero padding, both axes.
    pub pad: usize,
}

impl Conv2dShape {
    /// A square `k x k` conv.
    pub fn square(c_in: usize, c_out: usize, k: usize, stride: usize, pad: usize) -> Self {
        Conv2dShape {
            c_in,
            c_out,
            kh: k,
            kw: k,
            stride,
            pad,
        }
    }

    /// Output size for an `h x w` input: `(h + 2 pad - kh) / stride + 1`,
    /// `None` when the kernel does not fit. The one formula every caller uses.
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let axis = |n: usize, k: usize| {
            (n + 2 * self.pad)
                .checked_sub(k)
                .map(|span| span / self.stride + 1)
        };
        Some((axis(h, self.kh)?, axis(w, self.kw)?))
    }

    /// Multiply-adds for one `h x w` input image.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        let (oh, ow) = self.out_size(h, w).unwrap_or((0, 0));
        (oh * ow * self.c_out * self.kh * self.kw * self.c_in) as u64
    }
}

/// Checks PyTorch Conv2d weights `[c_out, c_in, kh, kw]` and an optional
/// `bias [c_out]` against `shape` before a packer (`what`) reads them.
pub(crate) fn check_weights(
    what: &str,
    shape: Conv2dShape,
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Result<()> {
    let Conv2dShape {
        c_in,
        c_out,
        kh,
        kw,
        stride,
        ..
    } = shape;
    if c_in == 0 || c_out == 0 || kh == 0 || kw == 0 || stride == 0 {
        return Err(Error::invalid(what, format!("degenerate shape {shape:?}")));
    }
    let want = [c_out, c_in, kh, kw]
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| Error::invalid(what, format!("shape {shape:?} overflows")))?;
    if weight.len() != want || bias.is_some_and(|b| b.len() != c_out) {
        return Err(Error::invalid(
            what,
            format!(
                "weight has {} values and bias {:?}, shape {shape:?} needs {want} and {c_out}",
                weight.len(),
                bias.map(<[f32]>::len)
            ),
        ));
    }
    Ok(())
}

/// A conv's weights packed for one kernel path.
#[derive(Clone, Debug)]
pub struct PackedConv2d {
    shape: Conv2dShape,
    isa: Isa,
    nr: usize,
    panels: usize,
    /// `[panel][ky][kx][c_in][nr]`, zero past `c_out`.
    weights: AlignedBuffer,
    /// `[panels * nr]`, zero past `c_out`.
    bias: AlignedBuffer,
}

impl PackedConv2d {
    /// Packs PyTorch Conv2d weights `[c_out, c_in, kh, kw]` and an optional
    /// `bias [c_out]` for `isa` (which must be available on this CPU).
    pub fn pack(
        isa: Isa,
        shape: Conv2dShape,
        weight: &[f32],
        bias: Option<&[f32]>,
    ) -> Result<Self> {
        let isa = isa.require()?;
        check_weights("conv2d", shape, weight, bias)?;
        let Conv2dShape {
            c_in,
            c_out,
            kh,
            kw,
            ..
        } = shape;
        let nr = panel_width(isa);
        let panels = c_out.div_ceil(nr);
        let per_panel = kh * kw * c_in * nr;
        let mut packed = AlignedBuffer::zeros(panels * per_panel);
        for o in 0..c_out {
            let (p, n) = (o / nr, o % nr);
            for i in 0..c_in {
                for ky in 0..kh {
                    for kx in 0..kw {
                        let k = (ky * kw + kx) * c_in + i;
                        packed[p * per_panel + k * nr + n] =
                            weight[((o * c_in + i) * kh + ky) * kw + kx];
                    }
                }
            }
        }
        Ok(PackedConv2d {
            shape,
            isa,
            nr,
            panels,
            weights: packed,
            bias: padded_bias(bias, panels, nr),
        })
    }

    /// The conv's shape.
    pub fn shape(&self) -> Conv2dShape {
        self.shape
    }

    /// The path the weights were packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }
}

/// One call of [`conv2d`].
pub struct Conv2dArgs<'a> {
    /// Input images (`c == c_in`, `border >= pad`).
    pub input: &'a [f32],
    /// Layout of `input`.
    pub in_layout: ImageLayout,
    /// Output images (`c == c_out`, size from [`Conv2dShape::out_size`]).
    pub output: &'a mut [f32],
    /// Layout of `output` (any border; only the interior is written).
    pub out_layout: ImageLayout,
    /// Applied at store time, after the bias.
    pub activation: Activation,
    /// If given, `[batch][out_h][c_out]`: the sum over each output row of
    /// the stored values, per channel (squeeze-excitation pools these).
    pub row_sums: Option<&'a mut [f32]>,
}

/// Runs `conv` on `args`, spread over `pool`. Each parallel item is one
/// (image, output row, panel) triple, so results do not depend on the
/// thread count.
pub fn conv2d(pool: &ThreadPool, conv: &PackedConv2d, args: Conv2dArgs<'_>) -> Result<()> {
    check_args(conv, &args)?;
    let (mr, _, _) = tile_of(conv.isa);
    let out = args.out_layout;
    // Item = (image, output row, panel): the row's interior pixels by the
    // panel's channels, and the same row's sums.
    let mut output = OutputGrid::new(
        args.output,
        Blocks::image_rows(out).with_col_blocks(conv.nr),
    );
    let sums_blocks = Blocks::rows(out.c, out.batch * out.h, 1).with_col_blocks(conv.nr);
    let has_row_sums = args.row_sums.is_some();
    let mut row_sums = OutputGrid::new(args.row_sums.unwrap_or_default(), sums_blocks);
    let job = Job {
        conv,
        input: args.input,
        in_layout: args.in_layout,
        out_layout: out,
        activation: args.activation,
        has_row_sums,
        tiles: RowTiles::new(out.w, mr),
    };
    pool.run_grid([&mut output, &mut row_sums], &|item, [out, sums]| {
        run_on(conv.isa, &job, item, (out, sums))
    })
}

fn check_args(conv: &PackedConv2d, a: &Conv2dArgs<'_>) -> Result<()> {
    let s = conv.shape;
    let (i, o) = (a.in_layout, a.out_layout);
    let mut bad = Problems::new();
    if i.c != s.c_in {
        bad.push(format!("input has {} channels, conv wants {}", i.c, s.c_in));
    }
    if o.c != s.c_out {
        bad.push(format!(
            "output has {} channels, conv makes {}",
            o.c, s.c_out
        ));
    }
    if i.batch != o.batch {
        bad.push("input and output batch differ");
    }
    match s.out_size(i.h, i.w) {
        Some(size) if size == (o.h, o.w) => {}
        got => bad.push(format!(
            "output is {}x{}, a {}x{} input gives {got:?}",
            o.h, o.w, i.h, i.w
        )),
    }
    if i.border < s.pad {
        bad.push(format!(
            "input border {} is less than the padding {}",
            i.border, s.pad
        ));
    }
    if a.input.len() < i.buffer_len() {
        bad.push("input buffer shorter than its layout");
    }
    if a.output.len() < o.buffer_len() {
        bad.push("output buffer shorter than its layout");
    }
    if a.row_sums
        .as_ref()
        .is_some_and(|sums| sums.len() < o.batch * o.h * s.c_out)
    {
        bad.push("row_sums shorter than [batch][out_h][c_out]");
    }
    bad.into_result("conv2d call")
}

/// Everything a parallel item reads, checked by `check_args`.
struct Job<'a> {
    conv: &'a PackedConv2d,
    input: &'a [f32],
    in_layout: ImageLayout,
    out_layout: ImageLayout,
    activation: Activation,
    /// Whether the call wants the row sums (their blocks are empty if not).
    has_row_sums: bool,
    tiles: RowTiles,
}

impl TiledKernel for Job<'_> {
    /// The item's output row of one panel (a row per pixel), and that
    /// row's sums (one row).
    type Out<'b> = (BlockMut<'b>, BlockMut<'b>);

    /// One output row of one panel: the panel's weights stay in cache while
    /// the row's tiles run.
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        (mut out, mut row_sums): Self::Out<'_>,
    ) {
        let panels = self.conv.panels;
        let (b, oy, panel) = (
            item / (self.out_layout.h * panels),
            (item / panels) % self.out_layout.h,
            item % panels,
        );
        let mut sums = [s.splat(0.0); NV];
        for i in 0..self.tiles.count {
            let cols = self.tiles.get(i);
            with_rows!(cols.len(), MR, |M| tile::<S, M, NV>(
                s, self, b, oy, panel, cols, &mut out, &mut sums
            ));
        }
        if self.has_row_sums {
            let c_out = self.conv.shape.c_out;
            let row = row_sums.row_mut(0);
            for (v, &sum) in sums.iter().enumerate() {
                let col = panel * self.conv.nr + v * S::LANES;
                if col >= c_out {
                    break;
                }
                let width = (c_out - col).min(S::LANES);
                store_partial(s, &mut row[v * S::LANES..], sum, width);
            }
        }
    }
}

/// `M` output pixels `cols` of row `oy` by one panel of channels, into the
/// item's block `out` (pixel `x` of the row is its row `x`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile<S: Simd, const M: usize, const NV: usize>(
    s: S,
    job: &Job<'_>,
    b: usize,
    oy: usize,
    panel: usize,
    cols: Range<usize>,
    out: &mut BlockMut<'_>,
    sums: &mut [S::V; NV],
) {
    let conv = job.conv;
    let sh = conv.shape;
    let il = job.in_layout;
    let nr = conv.nr;
    // Top-left input pixel of the tile's first output, in bordered
    // coordinates (>= 0 because border >= pad).
    let iy = oy * sh.stride + il.border - sh.pad;
    let ix = cols.start * sh.stride + il.border - sh.pad;
    // The outputs' lines are fetched while the tile accumulates: an output
    // bigger than L2 (56x56x256 is 3.2 MB) otherwise makes every store of
    // the epilogue wait for its line.
    for r in 0..M {
        let row = out.row_mut(cols.start + r);
        for v in 0..NV {
            prefetch_for_write(row.as_ptr().wrapping_add(v * S::LANES));
        }
    }
    let mut acc = [[s.splat(0.0); NV]; M];
    // `check_args` verified that the input covers `in_layout` and that the
    // output size matches, so every tap of every pixel of the tile lies
    // inside the bordered image.
    let panel_len = sh.kh * sh.kw * sh.c_in * nr;
    let op = Operands {
        a: &job.input[b * il.image_stride() + iy * il.row_stride() + ix * il.c..],
        segment_stride: il.row_stride(),
        segments: sh.kh,
        run: sh.kw * sh.c_in,
        row_step: sh.stride * sh.c_in,
        w: &conv.weights[panel * panel_len..][..panel_len],
    };
    accumulate::<S, M, NV>(s, &mut acc, op);
    let widths = panel_widths::<S, NV>(sh.c_out.saturating_sub(panel * nr));
    let bias = load_panel(s, &conv.bias[panel * nr..], &widths);
    for (r, acc_row) in acc.iter().enumerate() {
        let y: [S::V; NV] =
            std::array::from_fn(|v| activate(s, job.activation, s.add(acc_row[v], bias[v])));
        // Lanes past `c_out` are zero weights and zero bias, but an
        // activation may map 0 to non-zero (sigmoid): mask them out of
        // the sums by storing only `width` lanes and summing what is kept.
        for ((sum, &y), &width) in sums.iter_mut().zip(&y).zip(&widths) {
            let kept = match width {
                w if w == S::LANES => y,
                0 => s.splat(0.0),
                w => keep_first(s, y, w),
            };
            *sum = s.add(*sum, kept);
        }
        store_panel(s, out.row_mut(cols.start + r), &widths, &y);
    }
}

/// `v` with the lanes from `width` on set to zero.
#[inline(always)]
fn keep_first<S: Simd>(s: S, v: S::V, width: usize) -> S::V {
    let mut buf = [0.0f32; 16];
    s.store_slice(&mut buf, v);
    buf[width..].fill(0.0);
    s.load_slice(&buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_size_matches_pytorch() {
        let stem = Conv2dShape::square(3, 64, 7, 2, 3);
        assert_eq!(stem.out_size(224, 224), Some((112, 112)));
        assert_eq!(stem.out_size(72, 72), Some((36, 36)));
        let down = Conv2dShape::square(64, 64, 3, 2, 1);
        assert_eq!(down.out_size(9, 9), Some((5, 5)));
        assert_eq!(down.out_size(56, 56), Some((28, 28)));
        let proj = Conv2dShape::square(256, 512, 1, 2, 0);
        assert_eq!(proj.out_size(9, 9), Some((5, 5)));
        assert_eq!(Conv2dShape::square(1, 1, 5, 1, 0).out_size(3, 3), None);
    }
}
