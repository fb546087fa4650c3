//! NHWC pooling and the squeeze-excitation residual pass, vectorised over
//! channels.
//!
//! - [`max_pool_3x3_s2`]: the stem's 3x3 / stride 2 / pad 1 max-pool, with
//!   PyTorch's semantics (padding never wins: windows are clipped to the
//!   image instead of reading a border).
//! - [`global_avg_pool`]: mean over all pixels, per channel.
//! - [`se_residual`]: one pass that finishes a bottleneck unit and starts the
//!   next: `y = shortcut + r * z[c]`, then `a = act(y * scale[c] + shift[c])`
//!   (the next unit's `elu(bn1(y))`, or `elu(bn_final(y))` for F5), writing
//!   `y` only when someone reads it.

use crate::error::{Problems, Result};
use crate::kernels::conv2d::ImageLayout;
use crate::kernels::isa::Isa;
use crate::kernels::parallel::{BlockMut, Blocks, OutputGrid, ThreadPool};
use crate::kernels::simd::Simd;
use crate::kernels::tile::{
    Activation, TiledKernel, activate, load_partial, run_on, store_partial,
};

/// Output size of the 3x3 / stride 2 / pad 1 max-pool:
/// `(h + 2 - 3) / 2 + 1`, written so that an empty side gives 0.
pub fn max_pool_out(h: usize, w: usize) -> (usize, usize) {
    (h.div_ceil(2), w.div_ceil(2))
}

/// Values per vector step over channels: `(start, width)` chunks of `c`.
#[inline(always)]
fn chunks<S: Simd>(c: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..c.div_ceil(S::LANES)).map(move |i| (i * S::LANES, (c - i * S::LANES).min(S::LANES)))
}

fn check_buffer(bad: &mut Problems, name: &str, len: usize, layout: ImageLayout) {
    if len < layout.buffer_len() {
        bad.push(format!("{name} buffer shorter than its layout"));
    }
}

/// 3x3 max-pool, stride 2, padding 1 (padding never selected).
pub fn max_pool_3x3_s2(
    pool: &ThreadPool,
    isa: Isa,
    input: &[f32],
    in_layout: ImageLayout,
    output: &mut [f32],
    out_layout: ImageLayout,
) -> Result<()> {
    let isa = isa.require()?;
    let mut bad = Problems::new();
    if (out_layout.h, out_layout.w) != max_pool_out(in_layout.h, in_layout.w)
        || out_layout.c != in_layout.c
        || out_layout.batch != in_layout.batch
        || in_layout.h == 0
        || in_layout.w == 0
    {
        bad.push(format!(
            "output layout {out_layout:?} does not match input {in_layout:?}"
        ));
    }
    check_buffer(&mut bad, "input", input.len(), in_layout);
    check_buffer(&mut bad, "output", output.len(), out_layout);
    bad.into_result("max_pool call")?;
    let job = MaxPool {
        input,
        il: in_layout,
        ol: out_layout,
    };
    let mut output = OutputGrid::new(output, Blocks::image_rows(out_layout));
    pool.run_grid([&mut output], &|item, [out]| run_on(isa, &job, item, out))
}

struct MaxPool<'a> {
    input: &'a [f32],
    il: ImageLayout,
    ol: ImageLayout,
}

impl TiledKernel for MaxPool<'_> {
    /// The item's output row, a row per pixel.
    type Out<'b> = BlockMut<'b>;

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut out: BlockMut<'_>,
    ) {
        let (il, ol) = (self.il, self.ol);
        let (b, oy) = (item / ol.h, item % ol.h);
        // The window's rows and columns, clamped into the image: a clamped
        // tap repeats one of the window's own (2 oy or h - 1 = 2 oy), which
        // leaves the max unchanged, and every window then has nine taps, a
        // loop without branches.
        let clamp = |at: usize, d: usize, n: usize| (2 * at + d).saturating_sub(1).min(n - 1);
        let ys: [usize; 3] = std::array::from_fn(|d| clamp(oy, d, il.h));
        for ox in 0..ol.w {
            let xs: [usize; 3] = std::array::from_fn(|d| clamp(ox, d, il.w));
            let taps: [&[f32]; 9] =
                std::array::from_fn(|k| &self.input[il.pixel(b, ys[k / 3], xs[k % 3])]);
            let pixel = out.row_mut(ox);
            for (c, width) in chunks::<S>(il.c) {
                let mut m = s.splat(f32::NEG_INFINITY);
                for tap in &taps {
                    m = s.max(load_partial(s, &tap[c..], width), m);
                }
                store_partial(s, &mut pixel[c..], m, width);
            }
        }
    }
}

/// Mean over every pixel, per channel: `[B, H, W, C]` to `[B, C]`.
pub fn global_avg_pool(
    pool: &ThreadPool,
    isa: Isa,
    input: &[f32],
    layout: ImageLayout,
    output: &mut [f32],
) -> Result<()> {
    let isa = isa.require()?;
    let mut bad = Problems::new();
    check_buffer(&mut bad, "input", input.len(), layout);
    if output.len() < layout.batch * layout.c {
        bad.push("output shorter than [batch][channels]");
    }
    if layout.h * layout.w == 0 {
        bad.push("empty image");
    }
    bad.into_result("global_avg_pool call")?;
    let job = AvgPool { input, layout };
    let mut output = OutputGrid::new(output, Blocks::rows(layout.c, layout.batch, 1));
    pool.run_grid([&mut output], &|item, [out]| run_on(isa, &job, item, out))
}

struct AvgPool<'a> {
    input: &'a [f32],
    layout: ImageLayout,
}

impl TiledKernel for AvgPool<'_> {
    /// Image `b`'s row of `[batch][c]`.
    type Out<'b> = BlockMut<'b>;

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        b: usize,
        mut out: BlockMut<'_>,
    ) {
        let l = self.layout;
        let inv = s.splat(1.0 / (l.h * l.w) as f32);
        let means = out.row_mut(0);
        for (c, width) in chunks::<S>(l.c) {
            let mut acc = s.splat(0.0);
            for y in 0..l.h {
                for x in 0..l.w {
                    acc = s.add(
                        acc,
                        load_partial(s, &self.input[l.index(b, y, x, c)..], width),
                    );
                }
            }
            store_partial(s, &mut means[c..], s.mul(acc, inv), width);
        }
    }
}

/// Inputs and outputs of [`se_residual`]; all images share `layout`'s size
/// and channel count (borders may differ).
pub struct SeResidualArgs<'a> {
    /// The residual branch `r` (the unit's conv3 output).
    pub r: (&'a [f32], ImageLayout),
    /// The shortcut: the unit's input `x` or its projection.
    pub shortcut: (&'a [f32], ImageLayout),
    /// Excitation weights `[batch][c]`, in (0, 1).
    pub z: &'a [f32],
    /// Per-channel affine of the following pre-activation (folded BN).
    pub scale: &'a [f32],
    /// See `scale`.
    pub shift: &'a [f32],
    /// The following activation.
    pub activation: Activation,
    /// Where to store `y`, if anything reads it.
    pub y: Option<(&'a mut [f32], ImageLayout)>,
    /// Where to store `act(y * scale + shift)`.
    pub a: (&'a mut [f32], ImageLayout),
}

/// `y = shortcut + r * z`, `a = act(y * scale + shift)`, in one pass.
pub fn se_residual(pool: &ThreadPool, isa: Isa, args: SeResidualArgs<'_>) -> Result<()> {
    let isa = isa.require()?;
    let rl = args.r.1;
    let same = |l: ImageLayout| l.batch == rl.batch && l.h == rl.h && l.w == rl.w && l.c == rl.c;
    let mut bad = Problems::new();
    for (name, len, l) in [
        ("r", args.r.0.len(), rl),
        ("shortcut", args.shortcut.0.len(), args.shortcut.1),
        ("a", args.a.0.len(), args.a.1),
    ] {
        if !same(l) {
            bad.push(format!("{name} layout {l:?} differs from r's {rl:?}"));
        }
        check_buffer(&mut bad, name, len, l);
    }
    if let Some((y, l)) = &args.y {
        if !same(*l) {
            bad.push(format!("y layout {l:?} differs from r's {rl:?}"));
        }
        check_buffer(&mut bad, "y", y.len(), *l);
    }
    if args.z.len() < rl.batch * rl.c || args.scale.len() < rl.c || args.shift.len() < rl.c {
        bad.push("z, scale or shift shorter than the channels");
    }
    bad.into_result("se_residual call")?;
    let job = SeResidual {
        r: args.r,
        shortcut: args.shortcut,
        z: args.z,
        scale: args.scale,
        shift: args.shift,
        activation: args.activation,
    };
    let has_y = args.y.is_some();
    // Without `y`, its blocks are the (empty) blocks of an empty buffer.
    let (y, y_layout) = args.y.unwrap_or((&mut [], args.a.1));
    let mut y = OutputGrid::new(y, Blocks::image_rows(y_layout));
    let mut a = OutputGrid::new(args.a.0, Blocks::image_rows(args.a.1));
    pool.run_grid([&mut y, &mut a], &|item, [y, a]| {
        run_on(isa, &job, item, (has_y.then_some(y), a))
    })
}

struct SeResidual<'a> {
    r: (&'a [f32], ImageLayout),
    shortcut: (&'a [f32], ImageLayout),
    z: &'a [f32],
    scale: &'a [f32],
    shift: &'a [f32],
    activation: Activation,
}

impl TiledKernel for SeResidual<'_> {
    /// The item's row of `y` (when stored) and of `a`, a row per pixel.
    type Out<'b> = (Option<BlockMut<'b>>, BlockMut<'b>);

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        (mut y_out, mut a_out): Self::Out<'_>,
    ) {
        let rl = self.r.1;
        let (b, py) = (item / rl.h, item % rl.h);
        let c = rl.c;
        let z = &self.z[b * c..][..c];
        let (scale, shift) = (&self.scale[..c], &self.shift[..c]);
        // Whole vectors first, walked in lockstep by exact chunks (which
        // need no check per load), then the narrower rest of `c`.
        let whole = c / S::LANES * S::LANES;
        for px in 0..rl.w {
            let r = &self.r.0[rl.pixel(b, py, px)];
            let shortcut = &self.shortcut.0[self.shortcut.1.pixel(b, py, px)];
            let mut y_pixel = y_out.as_mut().map(|y| y.row_mut(px));
            let a_pixel = a_out.row_mut(px);
            let lanes = r[..whole]
                .chunks_exact(S::LANES)
                .zip(shortcut[..whole].chunks_exact(S::LANES))
                .zip(z[..whole].chunks_exact(S::LANES))
                .zip(scale[..whole].chunks_exact(S::LANES))
                .zip(shift[..whole].chunks_exact(S::LANES))
                .enumerate();
            for (i, ((((r, sc), z), scale), shift)) in lanes {
                let y = s.mul_add(s.load_slice(r), s.load_slice(z), s.load_slice(sc));
                let at = i * S::LANES;
                if let Some(y_pixel) = &mut y_pixel {
                    s.store_slice(&mut y_pixel[at..], y);
                }
                let a = s.mul_add(y, s.load_slice(scale), s.load_slice(shift));
                s.store_slice(&mut a_pixel[at..], activate(s, self.activation, a));
            }
            if whole < c {
                let width = c - whole;
                let part = |x: &[f32]| load_partial(s, &x[whole..], width);
                let y = s.mul_add(part(r), part(z), part(shortcut));
                if let Some(y_pixel) = &mut y_pixel {
                    store_partial(s, &mut y_pixel[whole..], y, width);
                }
                let a = s.mul_add(y, part(scale), part(shift));
                store_partial(
                    s,
                    &mut a_pixel[whole..],
                    activate(s, self.activation, a),
                    width,
                );
            }
        }
    }
}

/// `out = act(x * scale[c] + shift[c])` per pixel: a batch norm in
/// inference mode followed by its activation, where no other pass can carry
/// it (the first unit's pre-activation).
#[allow(clippy::too_many_arguments)]
pub fn affine_activation(
    pool: &ThreadPool,
    isa: Isa,
    input: &[f32],
    in_layout: ImageLayout,
    scale: &[f32],
    shift: &[f32],
    activation: Activation,
    output: &mut [f32],
    out_layout: ImageLayout,
) -> Result<()> {
    let isa = isa.require()?;
    let mut bad = Problems::new();
    let same = (in_layout.batch, in_layout.h, in_layout.w, in_layout.c)
        == (out_layout.batch, out_layout.h, out_layout.w, out_layout.c);
    if !same {
        bad.push(format!(
            "output layout {out_layout:?} does not match input {in_layout:?}"
        ));
    }
    check_buffer(&mut bad, "input", input.len(), in_layout);
    check_buffer(&mut bad, "output", output.len(), out_layout);
    if scale.len() < in_layout.c || shift.len() < in_layout.c {
        bad.push("scale or shift shorter than the channels");
    }
    bad.into_result("affine_activation call")?;
    let job = Affine {
        input,
        il: in_layout,
        scale,
        shift,
        activation,
    };
    let mut output = OutputGrid::new(output, Blocks::image_rows(out_layout));
    pool.run_grid([&mut output], &|item, [out]| run_on(isa, &job, item, out))
}

struct Affine<'a> {
    input: &'a [f32],
    il: ImageLayout,
    scale: &'a [f32],
    shift: &'a [f32],
    activation: Activation,
}

impl TiledKernel for Affine<'_> {
    /// The item's output row, a row per pixel.
    type Out<'b> = BlockMut<'b>;

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut out: BlockMut<'_>,
    ) {
        let il = self.il;
        let (b, y) = (item / il.h, item % il.h);
        let (scale, shift) = (&self.scale[..il.c], &self.shift[..il.c]);
        for x in 0..il.w {
            let input = &self.input[il.pixel(b, y, x)];
            let lanes = input
                .chunks(S::LANES)
                .zip(scale.chunks(S::LANES).zip(shift.chunks(S::LANES)))
                .zip(out.row_mut(x).chunks_mut(S::LANES));
            for ((v, (scale, shift)), dst) in lanes {
                let width = v.len();
                let v = load_partial(s, v, width);
                let (scale, shift) = (load_partial(s, scale, width), load_partial(s, shift, width));
                let a = activate(s, self.activation, s.mul_add(v, scale, shift));
                store_partial(s, dst, a, width);
            }
        }
    }
}
