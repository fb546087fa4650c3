//! The Winograd F(4x4, 3x3) kernel against the naive direct reference, on
//! every kernel path this CPU has and on 1 and 2 threads: every image size
//! around the 4-pixel tile (1..14, non-square too), channel counts off the
//! vector width and real ones, batch 1 and 2, with and without ELU, both
//! tile sizes, and both ways a call runs (one pass up to 128 output
//! channels, two passes above).
//!
//! Outputs are pre-filled with a NaN sentinel: an interior element the
//! kernel forgets to write fails the comparison, and every border or guard
//! element must keep the sentinel's bits.

mod common;

use common::{SplitMix64, assert_border_untouched, isas_to_test, poisoned, random_images};
use streetcross::Isa;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::conv2d::{Conv2dShape, ImageLayout};
use streetcross::kernels::reference;
use streetcross::kernels::reference::conv2d::Image;
use streetcross::kernels::tile::Activation;
use streetcross::kernels::winograd::{PackedWinograd, WinogradArgs, WinogradTile, winograd};

/// Error allowed per output, as a fraction of `sum |w| |x| + |bias|` (the
/// magnitude of the terms the output sums).
///
/// Winograd's rounding error is not that of the direct sum: each of the 36
/// transformed inputs mixes up to 36 inputs with coefficients up to 5
/// (`B`), the GEMM sums `c_in` of their products, and the output transform
/// mixes 36 of those with coefficients up to 8 (`A`), so the error grows
/// with the norms of the transforms (Barabasz et al., *Error analysis and
/// improving the accuracy of Winograd convolution for deep neural
/// networks*, 2020, find F(4x4) about 10x to 100x the direct error in
/// f32). Relative to the magnitude the measured worst case over these
/// cases is about 3e-6 for F(4x4) (25 ulps of f32; F(2x2) 2e-7), highest
/// with few input channels, where few terms average nothing out; the bound
/// is 3x that.
const TOL: f64 = 1e-5;

#[derive(Clone, Copy, Debug)]
struct Case {
    tile: WinogradTile,
    batch: usize,
    h: usize,
    w: usize,
    c_in: usize,
    c_out: usize,
    activation: Activation,
    in_border: usize,
    out_border: usize,
}

/// Runs `case` on `isa` with every pool: the threads must agree bit for
/// bit, the output must be within `TOL` of the reference, and nothing
/// outside the output's interior may be written. Returns the worst error
/// relative to the magnitude.
fn run_case(isa: Isa, pools: &[ThreadPool], case: Case, rng: &mut SplitMix64) -> f64 {
    let shape = Conv2dShape::square(case.c_in, case.c_out, 3, 1, 1);
    // Weights scaled like a trained layer's (fan-in), inputs in [-1, 1],
    // bias of the size of the outputs.
    let scale = 1.0 / ((9 * case.c_in) as f32).sqrt();
    let weight: Vec<f32> = rng
        .signed_vec(9 * case.c_in * case.c_out)
        .iter()
        .map(|w| w * scale)
        .collect();
    let bias = rng.signed_vec(case.c_out);
    let packed = PackedWinograd::pack_tiled(isa, case.tile, shape, &weight, Some(&bias)).unwrap();
    let il = ImageLayout::bordered(case.batch, case.h, case.w, case.c_in, case.in_border);
    let ol = ImageLayout::bordered(case.batch, case.h, case.w, case.c_out, case.out_border);
    // Poison the input border too: the kernel must not read it.
    let (input, images) = random_images(il, 0.0, f32::NAN, rng);
    // Scratch for one slot on odd heights: two threads then take turns.
    let slots = 2 - case.h % 2;
    let mut scratch = vec![f32::NAN; packed.scratch_len(case.batch, case.h, case.w, slots)];
    let mut results = Vec::new();
    for pool in pools {
        let what = format!("{isa} t{} {case:?}", pool.threads());
        let mut output = poisoned(ol);
        winograd(
            pool,
            &packed,
            WinogradArgs {
                input: &input,
                in_layout: il,
                output: &mut output,
                out_layout: ol,
                activation: case.activation,
                scratch: &mut scratch,
            },
        )
        .unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_border_untouched(&what, &output, ol);
        results.push(output);
    }
    for (i, r) in results.iter().enumerate().skip(1) {
        assert!(
            r.iter()
                .zip(&results[0])
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{isa} {case:?}: {} threads differ from {} threads",
            pools[i].threads(),
            pools[0].threads()
        );
    }

    let abs_w: Vec<f32> = weight.iter().map(|w| w.abs()).collect();
    let mut worst = 0.0f64;
    for (b, image) in images.iter().enumerate() {
        let mut want = reference::conv2d::conv2d(shape, image, &weight, Some(&bias));
        let abs_image = Image {
            data: image.data.iter().map(|x| x.abs()).collect(),
            ..image.clone()
        };
        let abs_bias: Vec<f32> = bias.iter().map(|b| b.abs()).collect();
        let magnitude = reference::conv2d::conv2d(shape, &abs_image, &abs_w, Some(&abs_bias));
        if case.activation == Activation::Elu {
            reference::activation::elu(&mut want.data);
        }
        for y in 0..case.h {
            for x in 0..case.w {
                for o in 0..case.c_out {
                    let at = (y * case.w + x) * case.c_out + o;
                    let got = results[0][ol.index(b, y, x, o)];
                    let (want, mag) = (f64::from(want.data[at]), f64::from(magnitude.data[at]));
                    // ELU is 1-Lipschitz, so the pre-activation bound holds
                    // after it; its own vector `exp` adds a few ulps.
                    let err = (f64::from(got) - want).abs();
                    let ratio = err / mag.max(f64::MIN_POSITIVE);
                    let bound = TOL * mag + 1e-6 * want.abs();
                    assert!(
                        err <= bound,
                        "{isa} {case:?}: image {b} pixel ({y}, {x}) channel {o} is {got}, the reference says {want} (|diff| {err:.3e}, magnitude {mag:.3e}, bound {bound:.3e})"
                    );
                    worst = worst.max(ratio);
                }
            }
        }
    }
    worst
}

fn pools() -> [ThreadPool; 2] {
    [ThreadPool::new(1).unwrap(), ThreadPool::new(2).unwrap()]
}

const SIZES: [usize; 9] = [1, 2, 3, 4, 5, 7, 9, 13, 14];
const TILES: [WinogradTile; 2] = [WinogradTile::F2, WinogradTile::F4];

#[test]
fn every_size_around_the_tile_matches_the_reference() {
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(0x3170_9a4d ^ isa as u64);
        let mut worst = [0.0f64; 2];
        for (i, &h) in SIZES.iter().enumerate() {
            for (j, &w) in SIZES.iter().enumerate() {
                for tile in TILES {
                    let (c_in, c_out) = [(3, 17), (17, 40), (40, 3), (20, 150)][(i + j) % 4];
                    let case = Case {
                        tile,
                        batch: 1 + (i + 2 * j) % 2,
                        h,
                        w,
                        c_in,
                        c_out,
                        activation: if (i + j) % 2 == 0 {
                            Activation::Elu
                        } else {
                            Activation::None
                        },
                        in_border: (i + j) % 3,
                        out_border: j % 2,
                    };
                    let w = &mut worst[(tile == WinogradTile::F4) as usize];
                    *w = w.max(run_case(isa, &pools, case, &mut rng));
                }
            }
        }
        eprintln!(
            "{isa}: worst error F2 {:.3e}, F4 {:.3e} of the magnitude",
            worst[0], worst[1]
        );
    }
}

#[test]
fn real_channel_counts_match_the_reference() {
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(0x5eed_0064 ^ isa as u64);
        let mut worst = [0.0f64; 2];
        for (batch, h, w, c) in [
            (1, 14, 14, 64),
            (2, 7, 7, 64),
            (1, 9, 13, 64),
            (1, 7, 7, 128),
            (2, 5, 14, 128),
            (1, 14, 9, 128),
            (1, 7, 7, 256),
            (2, 5, 6, 256),
        ] {
            for (activation, tile) in [Activation::None, Activation::Elu]
                .into_iter()
                .flat_map(|a| TILES.map(|t| (a, t)))
            {
                let case = Case {
                    tile,
                    batch,
                    h,
                    w,
                    c_in: c,
                    c_out: c,
                    activation,
                    in_border: 1,
                    out_border: 0,
                };
                let w = &mut worst[(tile == WinogradTile::F4) as usize];
                *w = w.max(run_case(isa, &pools, case, &mut rng));
            }
        }
        eprintln!(
            "{isa}: worst error F2 {:.3e}, F4 {:.3e} of the magnitude",
            worst[0], worst[1]
        );
    }
}

#[test]
fn bad_shapes_and_calls_are_errors() {
    let isa = Isa::Scalar;
    for shape in [
        Conv2dShape::square(4, 4, 3, 2, 1),
        Conv2dShape::square(4, 4, 3, 1, 0),
        Conv2dShape::square(4, 4, 1, 1, 0),
        Conv2dShape::square(0, 4, 3, 1, 1),
    ] {
        let n = shape.c_in * shape.c_out * shape.kh * shape.kw;
        assert!(PackedWinograd::pack(isa, shape, &vec![0.0; n], None).is_err());
        let f2 = PackedWinograd::pack_tiled(isa, WinogradTile::F2, shape, &vec![0.0; n], None);
        assert!(f2.is_err());
    }
    let shape = Conv2dShape::square(4, 5, 3, 1, 1);
    assert!(PackedWinograd::pack(isa, shape, &[0.0; 179], None).is_err());
    assert!(PackedWinograd::pack(isa, shape, &[0.0; 180], Some(&[0.0; 4])).is_err());
    let packed = PackedWinograd::pack(isa, shape, &[0.0; 180], None).unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let il = ImageLayout::dense(1, 6, 6, 4);
    let ol = ImageLayout::dense(1, 6, 6, 5);
    let input = vec![0.0; il.buffer_len()];
    let mut output = vec![0.0; ol.buffer_len()];
    let need = packed.scratch_len(1, 6, 6, 1);
    let mut scratch = vec![0.0; need];
    let call = |input: &[f32], il, output: &mut [f32], ol, scratch: &mut [f32]| {
        winograd(
            &pool,
            &packed,
            WinogradArgs {
                input,
                in_layout: il,
                output,
                out_layout: ol,
                activation: Activation::None,
                scratch,
            },
        )
    };
    assert!(call(&input, il, &mut output, ol, &mut scratch).is_ok());
    assert!(call(&input, il, &mut output, ol, &mut scratch[..need - 1]).is_err());
    assert!(call(&input[..10], il, &mut output, ol, &mut scratch).is_err());
    assert!(
        call(
            &input,
            il,
            &mut output,
            ImageLayout::dense(1, 5, 6, 5),
            &mut scratch
        )
        .is_err()
    );
    assert!(
        call(
            &input,
            ImageLayout::dense(1, 6, 6, 3),
            &mut output,
            ol,
            &mut scratch
        )
        .is_err()
    );
}
