//! NHWC 3x3 stride-1 pad-1 Conv2D by Winograd F(4x4, 3x3) or F(2x2, 3x3).
//!
//! Each `T x T` block of output pixels (a *tile*, T = 4 or 2) is computed
//! from the `P x P` input patch around it (P = T + 2): the patch is
//! transformed, `V = B^T d B`, the weights were transformed once at load
//! time, `U = G g G^T`, and then for each of the `P^2` transform points the
//! tile's `M = sum_ci U V` is one row of a small GEMM
//! `[tiles x c_in] x [c_in x c_out]`; finally `Y = A^T M A` gives the
//! `T^2` outputs. F(4x4) does 36 multiply-adds per (tile, c_in, c_out)
//! where the direct kernel does 144 (4x fewer), F(2x2) 16 for 36 (2.25x),
//! for the price of the transforms, which are linear in `c_in` or `c_out`
//! while the GEMM is linear in their product.
//!
//! **Tile size.** F(4x4) with the Lavin-Gray points 0, ±1, ±2, ∞ is the
//! default: its transforms have entries up to 5 (`B`) and 8 (`A`), so its
//! rounding error is about an order of magnitude above the direct sum's, up
//! to 3e-6 of the magnitude of the summed terms in `tests/winograd.rs`
//! (F(2x2): 2e-7); on the AtteNet goldens (tolerance 1e-4) the worst stage
//! moves from 0.04x to 0.09x the tolerance, so F(4x4) holds it with room.
//! F(2x2) is there for small maps with many channels, where F(4x4) has so
//! few tiles that its weights (4x the direct kernel's, F(2x2)'s are 1.8x)
//! make the call bound by memory bandwidth: `nets::attenet` picks per
//! layer, by measurement.
//!
//! **Layout.** Weights are packed at load time per transform point into
//! panels of `NR` output channels, `[point][panel][c_in][NR]`, the layout of
//! a 1x1 conv's, so the GEMM is the register-tiled microkernel
//! `accumulate` of `tile.rs` with the tiles as its rows. A call runs in
//! two passes of fixed items:
//! 1. one item per tile row: the input transform, vectorised over channels
//!    (contiguous in NHWC), into `V [point][tile][c_in rounded up to LANES]`
//!    for the whole batch;
//! 2. one item per (block of tiles, chunk of 32 output channels): the GEMMs
//!    of the block's rows of `V` with the chunk's panels into the item's own
//!    `M [point][tile][chunk]`, then the output transform, adding the bias
//!    and applying the activation as it stores straight into the NHWC
//!    output, clipped at the ragged right and bottom edges.
//!
//! Blocks are as large as an item's `M` allows in L2 (about 300 KB), so each
//! weight panel is read from memory as few times as possible: the large
//! layers (256 and 512 channels at 14x14 and 7x7) are bound by that traffic,
//! not by their multiply-adds, and are one block split only by chunks.
//! Convs of at most 128 output channels skip the first pass: each item
//! transforms its own block into its own `V`, which then stays in L2
//! instead of going through memory for the whole batch (1.8 MB at 64@56).
//!
//! Inputs outside the image read as zero whatever the input's border, so the
//! padding is implicit. The scratch belongs to the caller
//! ([`PackedWinograd::scratch_len`]), so a call allocates nothing: the
//! shared `V` and one slot per thread for the items' own `V` and `M`, which
//! an item claims when it starts and frees when done (so each thread keeps
//! reusing memory already in its L2). Since every output is computed by the
//! same operations in the same order whichever item and slot hold it,
//! results do not depend on the thread count.

use std::ops::Range;
use std::sync::{Mutex, MutexGuard, TryLockError};

use crate::error::{Error, Problems, Result};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::conv2d::{Conv2dShape, ImageLayout, check_weights};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::{
    BlockMut, Blocks, ImageTiles, OutputGrid, ThreadPool, TileBlockMut, TileGrid,
};
use crate::kernels::simd::Simd;
use crate::kernels::tile::{
    Activation, Operands, RowTiles, TiledKernel, accumulate, activate, load_partial, padded_bias,
    panel_width, run_on, store_partial, tile_of, with_rows,
};

/// Which Winograd variant a conv is packed for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum WinogradTile {
    /// F(2x2, 3x3): 4x4 patches, 16 points.
    F2,
    /// F(4x4, 3x3): 6x6 patches, 36 points.
    F4,
}

impl WinogradTile {
    /// Output pixels per tile side.
    pub fn size(self) -> usize {
        match self {
            WinogradTile::F2 => 2,
            WinogradTile::F4 => 4,
        }
    }

    /// Input pixels per patch side.
    fn patch(self) -> usize {
        self.size() + 2
    }

    /// Transform points per tile.
    fn points(self) -> usize {
        self.patch() * self.patch()
    }

    /// The weight transform `G` (`patch x 3`).
    fn g(self) -> &'static [[f64; 3]] {
        match self {
            WinogradTile::F2 => &G2,
            WinogradTile::F4 => &G4,
        }
    }
}

/// `G` of F(4, 3).
const G4: [[f64; 3]; 6] = [
    [1.0 / 4.0, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// `G` of F(2, 3).
const G2: [[f64; 3]; 4] = [
    [1.0, 0.0, 0.0],
    [0.5, 0.5, 0.5],
    [0.5, -0.5, 0.5],
    [0.0, 0.0, 1.0],
];

/// Output channels per chunk of the second pass (one panel on AVX-512):
/// the GEMM broadcasts each value of `V` once per panel whatever the
/// chunking, so small chunks cost little and give the threads more items.
const CHUNK_CHANNELS: usize = 32;

/// Convs with at most this many output channels run in one pass (below).
const FUSED_CHANNELS: usize = 128;

/// Floats of an item's `M` per transform point: 36 points of 2048 floats
/// are 288 KB, in L2 (1 MB) next to the weight panels streaming through.
const M_BUDGET: usize = 2048;

/// Most scratch slots of the second pass.
const MAX_SLOTS: usize = 64;

/// Floats of a block's `V` per transform point, read once per panel of the
/// chunk: 16384 floats are 64 KB.
const V_BUDGET: usize = 16384;

/// A 3x3 stride-1 pad-1 conv's weights, Winograd-transformed and packed for
/// one kernel path.
#[derive(Clone, Debug)]
pub struct PackedWinograd {
    shape: Conv2dShape,
    isa: Isa,
    tile: WinogradTile,
    nr: usize,
    panels: usize,
    /// `[point][panel][c_in][nr]`, zero past `c_out`.
    weights: AlignedBuffer,
    /// `[panels * nr]`, zero past `c_out`.
    bias: AlignedBuffer,
}

impl PackedWinograd {
    /// Whether `shape` is one this kernel runs: 3x3, stride 1, padding 1.
    pub fn supports(shape: Conv2dShape) -> bool {
        shape.kh == 3 && shape.kw == 3 && shape.stride == 1 && shape.pad == 1
    }

    /// Transforms and packs PyTorch Conv2d weights `[c_out, c_in, 3, 3]`
    /// and an optional `bias [c_out]` for F(4x4) on `isa` (which must be
    /// available).
    pub fn pack(
        isa: Isa,
        shape: Conv2dShape,
        weight: &[f32],
        bias: Option<&[f32]>,
    ) -> Result<Self> {
        Self::pack_tiled(isa, WinogradTile::F4, shape, weight, bias)
    }

    /// [`pack`](Self::pack) for the variant `tile`.
    pub fn pack_tiled(
        isa: Isa,
        tile: WinogradTile,
        shape: Conv2dShape,
        weight: &[f32],
        bias: Option<&[f32]>,
    ) -> Result<Self> {
        let isa = isa.require()?;
        if !Self::supports(shape) {
            return Err(Error::invalid(
                "winograd conv",
                format!("shape {shape:?} is not a 3x3 stride-1 pad-1 conv"),
            ));
        }
        check_weights("winograd conv", shape, weight, bias)?;
        let Conv2dShape { c_in, c_out, .. } = shape;
        let nr = panel_width(isa);
        let panels = c_out.div_ceil(nr);
        let per_point = panels * c_in * nr;
        let mut packed = AlignedBuffer::zeros(tile.points() * per_point);
        for o in 0..c_out {
            let (p, n) = (o / nr, o % nr);
            for i in 0..c_in {
                let g = &weight[(o * c_in + i) * 9..(o * c_in + i + 1) * 9];
                for (point, v) in transform_weights(tile, g).enumerate() {
                    packed[point * per_point + (p * c_in + i) * nr + n] = v;
                }
            }
        }
        Ok(PackedWinograd {
            shape,
            isa,
            tile,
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

    /// The Winograd variant.
    pub fn tile(&self) -> WinogradTile {
        self.tile
    }

    /// Scratch floats a call on `batch` images of `h x w` needs to run on
    /// up to `threads` threads at once (more threads wait for a slot).
    pub fn scratch_len(&self, batch: usize, h: usize, w: usize, threads: usize) -> usize {
        Plan::new(self, batch, h, w).scratch_len(threads)
    }
}

/// `G g G^T` of one 3x3 kernel `g [ky][kx]`, in f64, point `(i, j)` at
/// `i * patch + j`.
fn transform_weights(tile: WinogradTile, g: &[f32]) -> impl Iterator<Item = f32> + '_ {
    let gm = tile.g();
    let p = tile.patch();
    // (G g)[i][kx], then (G g G^T)[i][j].
    let gg = move |i: usize, kx: usize| -> f64 {
        (0..3).map(|ky| gm[i][ky] * f64::from(g[ky * 3 + kx])).sum()
    };
    (0..p * p).map(move |point| {
        let (i, j) = (point / p, point % p);
        (0..3).map(|kx| gg(i, kx) * gm[j][kx]).sum::<f64>() as f32
    })
}

/// How one call is split into items and its scratch laid out: fixed by the
/// shape, the batch and the path, never by the thread count.
#[derive(Clone, Copy, Debug)]
struct Plan {
    tile: WinogradTile,
    /// Tiles per image row and column, and in the whole batch.
    tiles_x: usize,
    tiles_y: usize,
    tiles: usize,
    /// Blocks of tiles of the second pass; block `b` is tiles
    /// `b * tiles / blocks ..`.
    blocks: usize,
    /// Output panels per chunk, and chunks.
    chunk_panels: usize,
    chunks: usize,
    /// `c_in` rounded up to the vector width: the row stride of `V`.
    cin_pad: usize,
    /// Most tiles in a block.
    block_max: usize,
    /// The conv's panel width.
    nr: usize,
    /// One pass: each item transforms its own block's input into its own
    /// `V`, which stays in L2 (the small-channel convs, whose `V` for the
    /// whole batch would go through memory). Otherwise `V` of the whole
    /// batch is shared by all items of the second pass.
    fused: bool,
}

impl Plan {
    fn new(conv: &PackedWinograd, batch: usize, h: usize, w: usize) -> Plan {
        let (_, _, lanes) = tile_of(conv.isa);
        let t = conv.tile.size();
        let (tiles_x, tiles_y) = (w.div_ceil(t), h.div_ceil(t));
        let tiles = batch * tiles_x * tiles_y;
        let fused = conv.panels * conv.nr <= FUSED_CHANNELS;
        let chunk_panels = if fused {
            conv.panels
        } else {
            (CHUNK_CHANNELS / conv.nr).clamp(1, conv.panels)
        };
        let chunks = conv.panels.div_ceil(chunk_panels);
        let cin_pad = conv.shape.c_in.next_multiple_of(lanes);
        let mut blocks = (tiles * chunk_panels * conv.nr)
            .div_ceil(M_BUDGET)
            .max((tiles * cin_pad).div_ceil(V_BUDGET))
            .clamp(1, tiles.max(1));
        // An even number of items when there are few keeps two threads
        // balanced (a rule of the shape alone, so results stay the same).
        if (blocks * chunks) % 2 == 1 && blocks * chunks < 8 && blocks < tiles {
            blocks += 1;
        }
        Plan {
            tile: conv.tile,
            tiles_x,
            tiles_y,
            tiles,
            blocks,
            chunk_panels,
            chunks,
            cin_pad,
            block_max: tiles.div_ceil(blocks),
            nr: conv.nr,
            fused,
        }
    }

    /// Items of the first pass: tile rows.
    fn rows(&self) -> usize {
        self.tiles / self.tiles_x.max(1)
    }

    /// Items of the second pass.
    fn items(&self) -> usize {
        self.blocks * self.chunks
    }

    /// Width of one chunk's rows in `M`.
    fn chunk_width(&self) -> usize {
        self.chunk_panels * self.nr
    }

    /// Floats of the shared `V` (none when fused).
    fn v_len(&self) -> usize {
        if self.fused {
            0
        } else {
            self.tile.points() * self.tiles * self.cin_pad
        }
    }

    /// Floats of a second-pass item's own `V` (none unless fused).
    fn own_v_len(&self) -> usize {
        if self.fused {
            self.tile.points() * self.block_max * self.cin_pad
        } else {
            0
        }
    }

    /// Floats of one second-pass item's own scratch: its `V`, then its `M`.
    fn item_len(&self) -> usize {
        self.own_v_len() + self.tile.points() * self.block_max * self.chunk_width()
    }

    /// The scratch: a zero pixel (what a patch reads outside the image),
    /// the shared `V`, then `slots` (at most `items`, at least 1, at most
    /// [`MAX_SLOTS`]) regions for the second-pass items' own.
    fn scratch_len(&self, slots: usize) -> usize {
        self.cin_pad + self.v_len() + self.slots(slots) * self.item_len()
    }

    /// Slots for `wanted` concurrent items.
    fn slots(&self, wanted: usize) -> usize {
        wanted.min(self.items()).clamp(1, MAX_SLOTS)
    }

    /// `(image, tile row, tile column)` of tile `t`.
    fn tile_at(&self, t: usize) -> (usize, usize, usize) {
        let per_image = self.tiles_x * self.tiles_y;
        let rem = t % per_image;
        (t / per_image, rem / self.tiles_x, rem % self.tiles_x)
    }

    /// Tiles of block `b`.
    fn block(&self, b: usize) -> Range<usize> {
        (b * self.tiles / self.blocks)..((b + 1) * self.tiles / self.blocks)
    }
}

/// One call of [`winograd`].
pub struct WinogradArgs<'a> {
    /// Input images (`c == c_in`, any border: outside the image reads as 0).
    pub input: &'a [f32],
    /// Layout of `input`.
    pub in_layout: ImageLayout,
    /// Output images (`c == c_out`, the input's size).
    pub output: &'a mut [f32],
    /// Layout of `output` (any border; only the interior is written).
    pub out_layout: ImageLayout,
    /// Applied at store time, after the bias.
    pub activation: Activation,
    /// At least [`PackedWinograd::scratch_len`] floats, any contents.
    pub scratch: &'a mut [f32],
}

/// Runs `conv` on `args`, spread over `pool` in the fixed items of the two
/// passes (see the module doc).
pub fn winograd(pool: &ThreadPool, conv: &PackedWinograd, args: WinogradArgs<'_>) -> Result<()> {
    let (i, o) = (args.in_layout, args.out_layout);
    let plan = Plan::new(conv, i.batch, i.h, i.w);
    let mut bad = Problems::new();
    if i.c != conv.shape.c_in {
        bad.push(format!(
            "input has {} channels, conv wants {}",
            i.c, conv.shape.c_in
        ));
    }
    if o.c != conv.shape.c_out {
        bad.push(format!(
            "output has {} channels, conv makes {}",
            o.c, conv.shape.c_out
        ));
    }
    if (i.batch, i.h, i.w) != (o.batch, o.h, o.w) {
        bad.push(format!(
            "output is {}x{}x{}, a 3x3 stride-1 pad-1 conv of {}x{}x{} keeps the size",
            o.batch, o.h, o.w, i.batch, i.h, i.w
        ));
    }
    if args.input.len() < i.buffer_len() {
        bad.push("input buffer shorter than its layout");
    }
    if args.output.len() < o.buffer_len() {
        bad.push("output buffer shorter than its layout");
    }
    if args.scratch.len() < plan.scratch_len(1) {
        bad.push(format!(
            "scratch holds {} floats, the call needs at least {}",
            args.scratch.len(),
            plan.scratch_len(1)
        ));
    }
    bad.into_result("winograd conv call")?;
    if plan.tiles == 0 {
        return Ok(());
    }
    let (zero, rest) = args.scratch.split_at_mut(plan.cin_pad);
    zero.fill(0.0);
    let (v, own) = rest.split_at_mut(plan.v_len());
    let slots = plan.slots(own.len() / plan.item_len().max(1));
    let mut own = own.chunks_exact_mut(plan.item_len().max(1)).take(slots);
    let job = Job {
        conv,
        plan,
        input: args.input,
        in_layout: i,
        activation: args.activation,
        zero,
        slots: std::array::from_fn(|_| Mutex::new(own.next().unwrap_or_default())),
        slot_count: slots,
    };
    if !plan.fused {
        match plan.tile {
            WinogradTile::F2 => job.input_pass::<4, 16>(pool, v)?,
            WinogradTile::F4 => job.input_pass::<6, 36>(pool, v)?,
        }
    }
    let tile_size = plan.tile.size();
    let tiles = ImageTiles::new(o, tile_size, plan.blocks, plan.chunk_width());
    let mut output = TileGrid::new(args.output, tiles)?;
    let gemm = GemmPass { job: &job, v };
    pool.run_tiles(&mut output, &|item, out| run_on(conv.isa, &gemm, item, out));
    Ok(())
}

/// Everything the items read, checked by `winograd`, and the second pass's
/// scratch slots.
struct Job<'a> {
    conv: &'a PackedWinograd,
    plan: Plan,
    input: &'a [f32],
    in_layout: ImageLayout,
    activation: Activation,
    /// `cin_pad` zeros.
    zero: &'a [f32],
    /// The first `slot_count` hold `item_len` floats each: a second-pass
    /// item's own `V` (when fused), then its `M`. An item locks a free one
    /// while it runs (the rest are empty and never locked).
    slots: [Mutex<&'a mut [f32]>; MAX_SLOTS],
    slot_count: usize,
}

impl<'a> Job<'a> {
    /// Locks a free slot. Items run at most one per thread at a time, so
    /// with as many slots as threads one is always free; with fewer, an
    /// item waits for one. Which slot an item gets changes only where its
    /// scratch lives, never its results; reusing the few slots keeps them in
    /// the threads' L2 instead of touching new memory per item.
    fn claim_slot(&self) -> MutexGuard<'_, &'a mut [f32]> {
        let slots = &self.slots[..self.slot_count];
        loop {
            for slot in slots {
                match slot.try_lock() {
                    Ok(guard) => return guard,
                    // An item panicked holding it: the scratch is rewritten
                    // before it is read, so it is as good as any.
                    Err(TryLockError::Poisoned(poisoned)) => return poisoned.into_inner(),
                    Err(TryLockError::WouldBlock) => {}
                }
            }
            std::thread::yield_now();
        }
    }

    /// The first pass: the input transform of every tile row into the
    /// shared `v` (`[point][tile][cin_pad]`, `N = P * P` points).
    fn input_pass<const P: usize, const N: usize>(
        &self,
        pool: &ThreadPool,
        v: &mut [f32],
    ) -> Result<()> {
        let plan = &self.plan;
        let mut points = v.chunks_exact_mut(plan.tiles * plan.cin_pad);
        let mut grids: [OutputGrid<'_>; N] = std::array::from_fn(|_| {
            let point = points.next().unwrap_or_default();
            OutputGrid::new(point, Blocks::rows(plan.cin_pad, plan.rows(), plan.tiles_x))
        });
        pool.run_grid(grids.each_mut(), &|item, rows| {
            run_on(self.conv.isa, &InputPass::<P, N>(self), item, rows)
        })
    }
}

/// The first pass (not when fused): item = one tile row of one image.
struct InputPass<'j, 'a, const P: usize, const N: usize>(&'j Job<'a>);

/// The second pass: item = (block, chunk), over the first pass's `v`
/// (empty when fused).
struct GemmPass<'j, 'a> {
    job: &'j Job<'a>,
    v: &'j [f32],
}

impl<const P: usize, const N: usize> TiledKernel for InputPass<'_, '_, P, N> {
    /// The item's tile row of each point of `V`, a row per tile.
    type Out<'b> = [BlockMut<'b>; N];

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        rows: [BlockMut<'_>; N],
    ) {
        let (job, plan) = (self.0, &self.0.plan);
        let tiles = item * plan.tiles_x..(item + 1) * plan.tiles_x;
        let mut rows = SharedRows {
            first: tiles.start,
            points: rows,
        };
        job.input_transform::<S, P, N>(s, tiles, &mut rows);
    }
}

/// Where the input transform writes a tile's `cin_pad` floats of each
/// point (`N` of them, the first `P * P` used).
trait PointRows<const N: usize> {
    fn rows(&mut self, tile: usize) -> [&mut [f32]; N];
}

/// The first pass's: the item's tile row of each point of the shared `V`,
/// from tile `first` on.
struct SharedRows<'b, const N: usize> {
    first: usize,
    points: [BlockMut<'b>; N],
}

impl<const N: usize> PointRows<N> for SharedRows<'_, N> {
    #[inline(always)]
    fn rows(&mut self, tile: usize) -> [&mut [f32]; N] {
        let first = self.first;
        self.points
            .each_mut()
            .map(|point| point.row_mut(tile - first))
    }
}

/// A fused item's own `V`: `[point][tile - first][cin_pad]`, points
/// `point_stride` apart.
struct OwnRows<'v> {
    v: &'v mut [f32],
    first: usize,
    point_stride: usize,
    cin_pad: usize,
}

impl<const N: usize> PointRows<N> for OwnRows<'_> {
    #[inline(always)]
    fn rows(&mut self, tile: usize) -> [&mut [f32]; N] {
        let at = (tile - self.first) * self.cin_pad;
        let mut points = self.v.chunks_exact_mut(self.point_stride);
        std::array::from_fn(|_| match points.next() {
            Some(point) => &mut point[at..at + self.cin_pad],
            None => &mut [],
        })
    }
}

impl TiledKernel for GemmPass<'_, '_> {
    /// The item's tiles by its chunk of channels.
    type Out<'b> = TileBlockMut<'b>;

    #[inline(always)]
    fn run_item<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        item: usize,
        mut out: TileBlockMut<'_>,
    ) {
        let job = self.job;
        let plan = &job.plan;
        let (block, chunk) = (item / plan.chunks, item % plan.chunks);
        let tiles = plan.block(block);
        if tiles.is_empty() {
            return;
        }
        let first = chunk * plan.chunk_panels;
        let panels = first..(first + plan.chunk_panels).min(job.conv.panels);
        let mut slot = job.claim_slot();
        let (own_v, m) = slot.split_at_mut(plan.own_v_len());
        let v = if plan.fused {
            let mut rows = OwnRows {
                v: &mut *own_v,
                first: tiles.start,
                point_stride: tiles.len() * plan.cin_pad,
                cin_pad: plan.cin_pad,
            };
            match plan.tile {
                WinogradTile::F2 => job.input_transform::<S, 4, 16>(s, tiles.clone(), &mut rows),
                WinogradTile::F4 => job.input_transform::<S, 6, 36>(s, tiles.clone(), &mut rows),
            }
            VView {
                data: own_v,
                rows: tiles.len(),
                first: tiles.start,
            }
        } else {
            VView {
                data: self.v,
                rows: plan.tiles,
                first: 0,
            }
        };
        job.gemm::<S, MR, NV>(s, tiles.clone(), panels.clone(), v, m);
        match plan.tile {
            WinogradTile::F2 => job.output_transform::<S, 4>(s, tiles, m, &mut out),
            WinogradTile::F4 => job.output_transform::<S, 6>(s, tiles, m, &mut out),
        }
    }
}

/// Where the transformed input of tiles `first..` lives: tile `t`'s row of
/// point `p` at `data[(p * rows + t - first) * cin_pad..]`.
#[derive(Clone, Copy)]
struct VView<'v> {
    data: &'v [f32],
    rows: usize,
    first: usize,
}

impl Job<'_> {
    /// `V = B^T d B` of `tiles` into `rows`; `P` is the patch side.
    #[inline(always)]
    fn input_transform<S: Simd, const P: usize, const N: usize>(
        &self,
        s: S,
        tiles: Range<usize>,
        rows: &mut impl PointRows<N>,
    ) {
        const { assert!(P * P <= N) };
        let (il, plan) = (self.in_layout, &self.plan);
        let t = P - 2;
        let c_in = self.conv.shape.c_in;
        for tile in tiles {
            let (b, ty, tx) = plan.tile_at(tile);
            // Patch pixel (r, c) is input pixel (t ty - 1 + r, t tx - 1 + c);
            // outside the image it reads the zero pixel.
            let mut at = [[&self.zero[..c_in]; P]; P];
            for (r, pixels) in at.iter_mut().enumerate() {
                let y = (t * ty + r).wrapping_sub(1);
                for (c, pixel) in pixels.iter_mut().enumerate() {
                    let x = (t * tx + c).wrapping_sub(1);
                    if y < il.h && x < il.w {
                        *pixel = &self.input[il.pixel(b, y, x)];
                    }
                }
            }
            let points = rows.rows(tile);
            let mut off = 0;
            while off < c_in {
                let width = (c_in - off).min(S::LANES);
                let mut d = [[s.splat(0.0); P]; P];
                for r in 0..P {
                    for c in 0..P {
                        d[r][c] = load_partial(s, &at[r][c][off..], width);
                    }
                }
                // Columns (along y), then rows (along x).
                let mut tmp = [[s.splat(0.0); P]; P];
                for c in 0..P {
                    let col = bt::<S, P>(s, &std::array::from_fn(|r| d[r][c]));
                    for r in 0..P {
                        tmp[r][c] = col[r];
                    }
                }
                for (r, row) in tmp.iter().enumerate() {
                    for (c, &val) in bt(s, row).iter().enumerate() {
                        // `off + LANES <= cin_pad`, a multiple of LANES
                        // above `off`.
                        s.store_slice(&mut points[r * P + c][off..], val);
                    }
                }
                off += S::LANES;
            }
        }
    }

    /// The GEMMs `M[point] = V[point][tiles] x U[point]` for `panels`,
    /// into `m [point][tile - tiles.start][chunk width]`.
    #[inline(always)]
    fn gemm<S: Simd, const MR: usize, const NV: usize>(
        &self,
        s: S,
        tiles: Range<usize>,
        panels: Range<usize>,
        v: VView<'_>,
        m: &mut [f32],
    ) {
        let (conv, plan) = (self.conv, &self.plan);
        let (c_in, nr, width) = (conv.shape.c_in, conv.nr, plan.chunk_width());
        let nt = tiles.len();
        let rows = RowTiles::new(nt, MR);
        for point in 0..plan.tile.points() {
            for panel in panels.clone() {
                for i in 0..rows.count {
                    let r = rows.get(i);
                    let op = Operands {
                        a: &v.data
                            [(point * v.rows + tiles.start - v.first + r.start) * plan.cin_pad..],
                        segment_stride: 0,
                        segments: 1,
                        run: c_in,
                        row_step: plan.cin_pad,
                        w: &conv.weights[(point * conv.panels + panel) * c_in * nr..][..c_in * nr],
                    };
                    let out =
                        &mut m[(point * nt + r.start) * width + (panel - panels.start) * nr..];
                    with_rows!(r.len(), MR, |M| gemm_tile::<S, M, NV>(s, op, out, width));
                }
            }
        }
    }

    /// `Y = A^T M A` of every tile of the block, plus bias and activation,
    /// into the item's block `out` of the output.
    #[inline(always)]
    fn output_transform<S: Simd, const P: usize>(
        &self,
        s: S,
        tiles: Range<usize>,
        m: &[f32],
        out: &mut TileBlockMut<'_>,
    ) {
        let (plan, conv) = (&self.plan, self.conv);
        let t = P - 2;
        let live_cols = out.cols();
        let width = plan.chunk_width();
        let point_stride = tiles.len() * width;
        for (local, tile) in tiles.enumerate() {
            let mut pixels = out.tile_mut(tile);
            let mut off = 0;
            while off < live_cols.len() {
                let col = live_cols.start + off;
                let live = (live_cols.len() - off).min(S::LANES);
                let mut mm = [[s.splat(0.0); P]; P];
                for (i, row) in mm.iter_mut().enumerate() {
                    for (j, val) in row.iter_mut().enumerate() {
                        let at = (i * P + j) * point_stride + local * width + off;
                        *val = s.load_slice(&m[at..]);
                    }
                }
                // Rows (along x), then columns (along y): `cols_t[k][i]`
                // is output column `k` of row `i` of the half-transform.
                let rows_t: [[S::V; 4]; P] = std::array::from_fn(|i| at(s, &mm[i]));
                let cols_t: [[S::V; P]; 4] =
                    std::array::from_fn(|k| std::array::from_fn(|i| rows_t[i][k]));
                let bias = s.load_slice(&conv.bias[col..]);
                for (k, column) in cols_t.iter().enumerate().take(t) {
                    let y = at(s, column);
                    for (u, &val) in y.iter().enumerate().take(t) {
                        // Pixels past the image's edge are clipped.
                        if let Some(pixel) = pixels.pixel_mut(u, k) {
                            let out = activate(s, self.activation, s.add(val, bias));
                            store_partial(s, &mut pixel[off..], out, live);
                        }
                    }
                }
                off += S::LANES;
            }
        }
    }
}

/// `M` tiles' accumulators over `c_in`, stored to `out` rows `width` apart.
#[inline(always)]
fn gemm_tile<S: Simd, const M: usize, const NV: usize>(
    s: S,
    op: Operands<'_>,
    out: &mut [f32],
    width: usize,
) {
    let mut acc = [[s.splat(0.0); NV]; M];
    accumulate::<S, M, NV>(s, &mut acc, op);
    for (r, row) in acc.iter().enumerate() {
        for (v, &val) in row.iter().enumerate() {
            s.store_slice(&mut out[r * width + v * S::LANES..], val);
        }
    }
}

/// `B^T d` along one axis of a patch of side `P` (6: F(4, 3), 4: F(2, 3)).
#[inline(always)]
fn bt<S: Simd, const P: usize>(s: S, d: &[S::V; P]) -> [S::V; P] {
    let mut o = *d;
    if P == 6 {
        bt6(s, d, &mut o);
    } else {
        bt4(s, d, &mut o);
    }
    o
}

#[inline(always)]
fn bt6<S: Simd>(s: S, d: &[S::V], o: &mut [S::V]) {
    let (four, m4, m5, two) = (s.splat(4.0), s.splat(-4.0), s.splat(-5.0), s.splat(2.0));
    let a = s.mul_add(m4, d[2], d[4]);
    let b = s.mul_add(m4, d[1], d[3]);
    let c = s.sub(d[4], d[2]);
    let e = s.mul(two, s.sub(d[3], d[1]));
    o[0] = s.mul_add(four, d[0], s.mul_add(m5, d[2], d[4]));
    o[1] = s.add(a, b);
    o[2] = s.sub(a, b);
    o[3] = s.add(c, e);
    o[4] = s.sub(c, e);
    o[5] = s.mul_add(four, d[1], s.mul_add(m5, d[3], d[5]));
}

#[inline(always)]
fn bt4<S: Simd>(s: S, d: &[S::V], o: &mut [S::V]) {
    o[0] = s.sub(d[0], d[2]);
    o[1] = s.add(d[1], d[2]);
    o[2] = s.sub(d[2], d[1]);
    o[3] = s.sub(d[1], d[3]);
}

/// `A^T m` along one axis of a patch of side `P`: the first `P - 2` lanes
/// of the result are the outputs.
#[inline(always)]
fn at<S: Simd, const P: usize>(s: S, m: &[S::V; P]) -> [S::V; 4] {
    let mut o = [s.splat(0.0); 4];
    if P == 6 {
        let (s12, d12) = (s.add(m[1], m[2]), s.sub(m[1], m[2]));
        let (s34, d34) = (s.add(m[3], m[4]), s.sub(m[3], m[4]));
        o[0] = s.add(s.add(m[0], s12), s34);
        o[1] = s.mul_add(s.splat(2.0), d34, d12);
        o[2] = s.mul_add(s.splat(4.0), s34, s12);
        o[3] = s.add(s.mul_add(s.splat(8.0), d34, d12), m[P - 1]);
    } else {
        o[0] = s.add(s.add(m[0], m[1]), m[2]);
        o[1] = s.sub(s.sub(m[1], m[2]), m[3]);
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::simd::Scalar;

    /// The transforms compute a 1-D correlation: `A^T [(G g) . (B^T d)]`
    /// equals `sum_k g[k] d[n + k]`, on small integers.
    fn check_1d<const P: usize>(tile: WinogradTile) {
        let d: [f32; P] = std::array::from_fn(|i| [3.0, -1.0, 4.0, 1.0, -5.0, 9.0][i]);
        let g = [2.0, -6.0, 5.0];
        let gg: Vec<f64> = tile
            .g()
            .iter()
            .map(|r| (0..3).map(|k| r[k] * g[k]).sum())
            .collect();
        let v = bt(Scalar, &d);
        let m: [f32; P] = std::array::from_fn(|i| (gg[i] * f64::from(v[i])) as f32);
        let y = at(Scalar, &m);
        for n in 0..tile.size() {
            let want: f64 = (0..3).map(|k| g[k] * f64::from(d[n + k])).sum();
            assert!(
                (f64::from(y[n]) - want).abs() < 1e-4,
                "{tile:?} {n}: {} vs {want}",
                y[n]
            );
        }
    }

    #[test]
    fn one_dimensional_transforms_are_a_correlation() {
        check_1d::<6>(WinogradTile::F4);
        check_1d::<4>(WinogradTile::F2);
    }
}
