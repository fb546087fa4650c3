//! The algorithms each conv family can run, listed once: the networks, the
//! kernel tests and the benches all iterate these lists and pack, run and
//! size scratch through them, and the networks choose by the cost rules
//! here.
//!
//! * [`Conv1dAlgorithm`]: a causal Conv1D layer, directly or by Toom-Cook in
//!   blocks of 3 or 4 steps.
//! * [`Conv3x3Algorithm`]: a 3x3 Conv2D, directly or by Winograd F(2x2, 3x3)
//!   or F(4x4, 3x3).

use crate::error::Result;
use crate::kernels::conv1d::{Conv1dArgs, Conv1dShape, PackedConv1d, conv1d};
use crate::kernels::conv2d::{Conv2dArgs, Conv2dShape, ImageLayout, PackedConv2d, conv2d};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::ThreadPool;
use crate::kernels::tile::Activation;
use crate::kernels::toom_conv1d::{
    PackedToomConv1d, ToomBlock, ToomCost, ToomScratch, toom_conv1d,
};
use crate::kernels::winograd::{PackedWinograd, WinogradArgs, WinogradTile, winograd};

/// How a causal Conv1D layer runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Conv1dAlgorithm {
    /// One multiply-add per live tap ([`conv1d`]).
    Direct,
    /// Toom-Cook in blocks of `ToomBlock` steps ([`toom_conv1d`]).
    Toom(ToomBlock),
}

impl Conv1dAlgorithm {
    /// Every algorithm, direct first.
    pub const ALL: [Conv1dAlgorithm; 3] = [
        Conv1dAlgorithm::Direct,
        Conv1dAlgorithm::Toom(ToomBlock::Three),
        Conv1dAlgorithm::Toom(ToomBlock::Four),
    ];

    /// The name `streetcross inspect` prints: `"direct"`, `"toom-cook-3"`
    /// or `"toom-cook-4"`.
    pub fn name(self) -> &'static str {
        match self {
            Conv1dAlgorithm::Direct => "direct",
            Conv1dAlgorithm::Toom(ToomBlock::Three) => "toom-cook-3",
            Conv1dAlgorithm::Toom(ToomBlock::Four) => "toom-cook-4",
        }
    }

    /// The algorithm estimated fastest by `cost` for calls on `sequences`
    /// sequences (see [`ToomCost::choice`]: Toom-Cook only when at least
    /// 10% faster and with fewer multiply-adds).
    pub fn choose(cost: &ToomCost, sequences: usize) -> Conv1dAlgorithm {
        cost.choice(sequences)
            .map_or(Conv1dAlgorithm::Direct, Conv1dAlgorithm::Toom)
    }

    /// The multiply-adds this algorithm does for `cost`'s call.
    pub fn macs(self, cost: &ToomCost) -> u64 {
        cost.macs(self.toom_block())
    }

    /// The Toom-Cook block size, `None` for the direct conv.
    pub fn toom_block(self) -> Option<ToomBlock> {
        match self {
            Conv1dAlgorithm::Direct => None,
            Conv1dAlgorithm::Toom(block) => Some(block),
        }
    }

    /// Packs `weight [c_out, c_in, kernel]` and `bias [c_out]` for this
    /// algorithm on `isa`.
    pub fn pack(
        self,
        isa: Isa,
        shape: Conv1dShape,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<PackedConv1dLayer> {
        match self {
            Conv1dAlgorithm::Direct => {
                PackedConv1d::pack(isa, shape, weight, bias).map(PackedConv1dLayer::Direct)
            }
            Conv1dAlgorithm::Toom(block) => PackedToomConv1d::pack(isa, shape, block, weight, bias)
                .map(|t| PackedConv1dLayer::Toom(Box::new(t))),
        }
    }
}

impl std::fmt::Display for Conv1dAlgorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A causal Conv1D layer packed for one [`Conv1dAlgorithm`].
#[derive(Debug)]
pub enum PackedConv1dLayer {
    /// Packed for [`Conv1dAlgorithm::Direct`].
    Direct(PackedConv1d),
    /// Packed for [`Conv1dAlgorithm::Toom`]; boxed: the packed point convs
    /// and transform tables.
    Toom(Box<PackedToomConv1d>),
}

impl PackedConv1dLayer {
    /// The algorithm it was packed for.
    pub fn algorithm(&self) -> Conv1dAlgorithm {
        match self {
            PackedConv1dLayer::Direct(_) => Conv1dAlgorithm::Direct,
            PackedConv1dLayer::Toom(c) => Conv1dAlgorithm::Toom(c.block()),
        }
    }

    /// The layer's shape.
    pub fn shape(&self) -> Conv1dShape {
        match self {
            PackedConv1dLayer::Direct(c) => c.shape(),
            PackedConv1dLayer::Toom(c) => c.shape(),
        }
    }

    /// Scratch for any call on up to `batch` sequences of `len` steps
    /// (empty for the direct conv); [`ToomScratch::max`] merges the
    /// scratch of several layers.
    pub fn scratch(&self, batch: usize, len: usize) -> ToomScratch {
        match self {
            PackedConv1dLayer::Direct(_) => ToomScratch::default(),
            PackedConv1dLayer::Toom(c) => c.scratch(batch, len),
        }
    }

    /// Runs the layer on `args` through `scratch` (made by
    /// [`PackedConv1dLayer::scratch`] for this layer or a bigger one).
    pub fn run(
        &self,
        pool: &ThreadPool,
        args: Conv1dArgs<'_>,
        scratch: &mut ToomScratch,
    ) -> Result<()> {
        match self {
            PackedConv1dLayer::Direct(c) => conv1d(pool, c, args),
            PackedConv1dLayer::Toom(c) => toom_conv1d(pool, c, args, scratch),
        }
    }
}

/// How a 3x3 Conv2D runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Conv3x3Algorithm {
    /// The direct kernel ([`conv2d`]), any stride.
    Direct,
    /// Winograd with output tiles of `WinogradTile` ([`winograd`]),
    /// stride 1 only.
    Winograd(WinogradTile),
}

impl Conv3x3Algorithm {
    /// Every algorithm, direct first.
    pub const ALL: [Conv3x3Algorithm; 3] = [
        Conv3x3Algorithm::Direct,
        Conv3x3Algorithm::Winograd(WinogradTile::F2),
        Conv3x3Algorithm::Winograd(WinogradTile::F4),
    ];

    /// Short name: `"direct"`, `"winograd-f2"` or `"winograd-f4"`.
    pub fn name(self) -> &'static str {
        match self {
            Conv3x3Algorithm::Direct => "direct",
            Conv3x3Algorithm::Winograd(WinogradTile::F2) => "winograd-f2",
            Conv3x3Algorithm::Winograd(WinogradTile::F4) => "winograd-f4",
        }
    }

    /// Whether this algorithm runs `shape`.
    pub fn supports(self, shape: Conv2dShape) -> bool {
        match self {
            Conv3x3Algorithm::Direct => true,
            Conv3x3Algorithm::Winograd(_) => PackedWinograd::supports(shape),
        }
    }

    /// The algorithm for a 3x3 conv of `shape` on `hw` input maps.
    ///
    /// Winograd wherever it runs (stride 1), the direct kernel otherwise.
    /// Maps of at most 8x8 (the 512-plane 7x7 stage) take F(2x2): F(4x4)
    /// has only 4 tiles there, so each of its weights (4x the direct
    /// kernel's, 38 MB at 512 planes) serves 4 GEMM rows and the call is
    /// bound by memory bandwidth; larger maps take F(4x4). Measured with
    /// `cargo bench --bench kernels -- "winograd/avx512/|conv2d/avx512/3x3_"`
    /// (median ms, 1 / 2 threads):
    ///
    /// | planes @ map | direct      | F(4x4)      | F(2x2)      |
    /// |--------------|-------------|-------------|-------------|
    /// | 64 @ 56      | 2.13 / 1.25 | 0.89 / 0.44 | 1.20 / 0.79 |
    /// | 128 @ 28     | 2.11 / 1.08 | 0.64 / 0.33 | 1.02 / 0.57 |
    /// | 256 @ 14     | 2.03 / 1.09 | 0.78 / 0.58 | 1.00 / 0.64 |
    /// | 512 @ 7      | 2.03 / 1.09 | 1.94 / 1.15 | 1.38 / 0.77 |
    pub fn choose(shape: Conv2dShape, hw: (usize, usize)) -> Conv3x3Algorithm {
        if !PackedWinograd::supports(shape) {
            Conv3x3Algorithm::Direct
        } else if hw.0 <= 8 && hw.1 <= 8 {
            Conv3x3Algorithm::Winograd(WinogradTile::F2)
        } else {
            Conv3x3Algorithm::Winograd(WinogradTile::F4)
        }
    }

    /// Packs `weight [c_out, c_in, 3, 3]` and `bias` for this algorithm on
    /// `isa`.
    pub fn pack(
        self,
        isa: Isa,
        shape: Conv2dShape,
        weight: &[f32],
        bias: Option<&[f32]>,
    ) -> Result<PackedConv3x3> {
        match self {
            Conv3x3Algorithm::Direct => {
                PackedConv2d::pack(isa, shape, weight, bias).map(PackedConv3x3::Direct)
            }
            Conv3x3Algorithm::Winograd(tile) => {
                PackedWinograd::pack_tiled(isa, tile, shape, weight, bias)
                    .map(PackedConv3x3::Winograd)
            }
        }
    }
}

impl std::fmt::Display for Conv3x3Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A 3x3 Conv2D packed for one [`Conv3x3Algorithm`].
#[derive(Debug)]
pub enum PackedConv3x3 {
    /// Packed for [`Conv3x3Algorithm::Direct`].
    Direct(PackedConv2d),
    /// Packed for [`Conv3x3Algorithm::Winograd`].
    Winograd(PackedWinograd),
}

/// One call of a [`PackedConv3x3`]: the arguments both algorithms take.
#[derive(Debug)]
pub struct Conv3x3Args<'a> {
    /// Input images, laid out by `in_layout` (bordered by the conv's pad).
    pub input: &'a [f32],
    /// Layout of `input`.
    pub in_layout: ImageLayout,
    /// Output images, laid out by `out_layout`.
    pub output: &'a mut [f32],
    /// Layout of `output`.
    pub out_layout: ImageLayout,
    /// Activation applied at store time.
    pub activation: Activation,
    /// Scratch of [`PackedConv3x3::scratch_len`] values (unused by the
    /// direct kernel).
    pub scratch: &'a mut [f32],
}

impl PackedConv3x3 {
    /// The algorithm it was packed for.
    pub fn algorithm(&self) -> Conv3x3Algorithm {
        match self {
            PackedConv3x3::Direct(_) => Conv3x3Algorithm::Direct,
            PackedConv3x3::Winograd(c) => Conv3x3Algorithm::Winograd(c.tile()),
        }
    }

    /// The conv's shape.
    pub fn shape(&self) -> Conv2dShape {
        match self {
            PackedConv3x3::Direct(c) => c.shape(),
            PackedConv3x3::Winograd(c) => c.shape(),
        }
    }

    /// Scratch values for a call on `batch` images of `h x w` with up to
    /// `threads` threads (0 for the direct kernel).
    pub fn scratch_len(&self, batch: usize, h: usize, w: usize, threads: usize) -> usize {
        match self {
            PackedConv3x3::Direct(_) => 0,
            PackedConv3x3::Winograd(c) => c.scratch_len(batch, h, w, threads),
        }
    }

    /// Runs the conv on `args`.
    pub fn run(&self, pool: &ThreadPool, args: Conv3x3Args<'_>) -> Result<()> {
        let Conv3x3Args {
            input,
            in_layout,
            output,
            out_layout,
            activation,
            scratch,
        } = args;
        match self {
            PackedConv3x3::Direct(c) => conv2d(
                pool,
                c,
                Conv2dArgs {
                    input,
                    in_layout,
                    output,
                    out_layout,
                    activation,
                    row_sums: None,
                },
            ),
            PackedConv3x3::Winograd(c) => winograd(
                pool,
                c,
                WinogradArgs {
                    input,
                    in_layout,
                    output,
                    out_layout,
                    activation,
                    scratch,
                },
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_distinct_and_listed_once() {
        let names: Vec<_> = Conv1dAlgorithm::ALL.iter().map(|a| a.name()).collect();
        assert_eq!(names, ["direct", "toom-cook-3", "toom-cook-4"]);
        let names: Vec<_> = Conv3x3Algorithm::ALL.iter().map(|a| a.name()).collect();
        assert_eq!(names, ["direct", "winograd-f2", "winograd-f4"]);
    }

    #[test]
    fn conv3x3_choice_per_attenet_stage() {
        // ResNet-50's 3x3 convs: stride 1 by Winograd, F(2x2) on the 7x7
        // stage, F(4x4) above; the stride-2 first unit of a stage directly.
        use WinogradTile::{F2, F4};
        for (planes, stride, hw, want) in [
            (64, 1, 56, Conv3x3Algorithm::Winograd(F4)),
            (128, 2, 56, Conv3x3Algorithm::Direct),
            (128, 1, 28, Conv3x3Algorithm::Winograd(F4)),
            (256, 1, 14, Conv3x3Algorithm::Winograd(F4)),
            (512, 2, 14, Conv3x3Algorithm::Direct),
            (512, 1, 7, Conv3x3Algorithm::Winograd(F2)),
            (64, 1, 8, Conv3x3Algorithm::Winograd(F2)),
            (64, 1, 9, Conv3x3Algorithm::Winograd(F4)),
        ] {
            let shape = Conv2dShape::square(planes, planes, 3, stride, 1);
            let got = Conv3x3Algorithm::choose(shape, (hw, hw));
            assert_eq!(got, want, "{planes} planes, stride {stride}, {hw}x{hw}");
            assert!(got.supports(shape));
        }
    }
}
