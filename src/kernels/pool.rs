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
use crate::kernels::parallel::{SendPtr, ThreadPool};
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
        input: input.as_ptr(),
        il: in_layout,
        output: SendPtr(output.as_mut_ptr()),
        ol: out_layout,
    };
    pool.run(out_layout.batch * out_layout.h, &|item| {
        run_on(isa, &job, item)
    });
    Ok(())
}

struct MaxPool {
    input: *const f32,
    il: ImageLayout,
    output: SendPtr,
    ol: ImageLayout,
}

// SAFETY: shared reads of the input; each item writes its own output row.
unsafe impl Sync for MaxPool {}

impl TiledKernel for MaxPool {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let (il, ol) = (self.il, self.ol);
        let (b, oy) = (item / ol.h, item % ol.h);
        let ys = (2 * oy).saturating_sub(1)..(2 * oy + 2).min(il.h);
        for ox in 0..ol.w {
            let xs = (2 * ox).saturating_sub(1)..(2 * ox + 2).min(il.w);
            for (c, width) in chunks::<S>(il.c) {
                let mut m = s.splat(f32::NEG_INFINITY);
                for y in ys.clone() {
                    for x in xs.clone() {
                        // SAFETY: (y, x) is inside the image, `width`
                        // channels from `c` are inside the pixel, and the
                        // caller checked the buffer covers the layout.
                        let v =
                            unsafe { load_partial(s, self.input.add(il.index(b, y, x, c)), width) };
                        m = s.max(v, m);
                    }
                }
                // SAFETY: as above, for the output row this item owns.
                unsafe { store_partial(s, self.output.0.add(ol.index(b, oy, ox, c)), m, width) };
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
    let job = AvgPool {
        input: input.as_ptr(),
        layout,
        output: SendPtr(output.as_mut_ptr()),
    };
    pool.run(layout.batch, &|item| run_on(isa, &job, item));
    Ok(())
}

struct AvgPool {
    input: *const f32,
    layout: ImageLayout,
    output: SendPtr,
}

// SAFETY: shared reads of the input; each item writes its own output row.
unsafe impl Sync for AvgPool {}

impl TiledKernel for AvgPool {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, b: usize) {
        let l = self.layout;
        let inv = s.splat(1.0 / (l.h * l.w) as f32);
        for (c, width) in chunks::<S>(l.c) {
            let mut acc = s.splat(0.0);
            for y in 0..l.h {
                for x in 0..l.w {
                    // SAFETY: inside the checked layout.
                    acc = s.add(acc, unsafe {
                        load_partial(s, self.input.add(l.index(b, y, x, c)), width)
                    });
                }
            }
            // SAFETY: `output` holds `[batch][c]`, checked by the caller.
            unsafe { store_partial(s, self.output.0.add(b * l.c + c), s.mul(acc, inv), width) };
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
        r: (args.r.0.as_ptr(), rl),
        shortcut: (args.shortcut.0.as_ptr(), args.shortcut.1),
        z: args.z.as_ptr(),
        scale: args.scale.as_ptr(),
        shift: args.shift.as_ptr(),
        activation: args.activation,
        y: args.y.map(|(y, l)| (SendPtr(y.as_mut_ptr()), l)),
        a: (SendPtr(args.a.0.as_mut_ptr()), args.a.1),
    };
    pool.run(rl.batch * rl.h, &|item| run_on(isa, &job, item));
    Ok(())
}

struct SeResidual {
    r: (*const f32, ImageLayout),
    shortcut: (*const f32, ImageLayout),
    z: *const f32,
    scale: *const f32,
    shift: *const f32,
    activation: Activation,
    y: Option<(SendPtr, ImageLayout)>,
    a: (SendPtr, ImageLayout),
}

// SAFETY: shared reads of the inputs; each item writes its own rows of `y`
// and `a`.
unsafe impl Sync for SeResidual {}

impl TiledKernel for SeResidual {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let rl = self.r.1;
        let (b, py) = (item / rl.h, item % rl.h);
        for px in 0..rl.w {
            for (c, width) in chunks::<S>(rl.c) {
                // SAFETY: every pointer below addresses `width` channels from
                // `c` of pixel (py, px) in a layout the caller checked, or
                // `width` values of `[batch][c]` / `[c]` vectors.
                unsafe {
                    let r = load_partial(s, self.r.0.add(rl.index(b, py, px, c)), width);
                    let sc = load_partial(
                        s,
                        self.shortcut.0.add(self.shortcut.1.index(b, py, px, c)),
                        width,
                    );
                    let z = load_partial(s, self.z.add(b * rl.c + c), width);
                    let y = s.mul_add(r, z, sc);
                    if let Some((out, l)) = self.y {
                        store_partial(s, out.0.add(l.index(b, py, px, c)), y, width);
                    }
                    let scale = load_partial(s, self.scale.add(c), width);
                    let shift = load_partial(s, self.shift.add(c), width);
                    let a = activate(s, self.activation, s.mul_add(y, scale, shift));
                    store_partial(s, self.a.0.0.add(self.a.1.index(b, py, px, c)), a, width);
                }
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
        input: input.as_ptr(),
        il: in_layout,
        scale: scale.as_ptr(),
        shift: shift.as_ptr(),
        activation,
        output: SendPtr(output.as_mut_ptr()),
        ol: out_layout,
    };
    pool.run(in_layout.batch * in_layout.h, &|item| {
        run_on(isa, &job, item)
    });
    Ok(())
}

struct Affine {
    input: *const f32,
    il: ImageLayout,
    scale: *const f32,
    shift: *const f32,
    activation: Activation,
    output: SendPtr,
    ol: ImageLayout,
}

// SAFETY: shared reads of the input; each item writes its own output row.
unsafe impl Sync for Affine {}

impl TiledKernel for Affine {
    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(&self, s: S, item: usize) {
        let (il, ol) = (self.il, self.ol);
        let (b, y) = (item / il.h, item % il.h);
        for x in 0..il.w {
            for (c, width) in chunks::<S>(il.c) {
                // SAFETY: pixel (y, x), channels `c..c + width`, inside the
                // checked layouts; scale and shift hold `c` channels.
                unsafe {
                    let v = load_partial(s, self.input.add(il.index(b, y, x, c)), width);
                    let scale = load_partial(s, self.scale.add(c), width);
                    let shift = load_partial(s, self.shift.add(c), width);
                    let a = activate(s, self.activation, s.mul_add(v, scale, shift));
                    store_partial(s, self.output.0.add(ol.index(b, y, x, c)), a, width);
                }
            }
        }
    }
}
