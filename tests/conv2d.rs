//! The NHWC Conv2D kernel and the pooling / squeeze-excitation passes
//! against the naive references, on every kernel path this CPU has and on 1
//! and 2 threads: seeded random shapes, the shapes around every register
//! tile, the ResNet-50 layer shapes at reduced spatial size, and bad calls.
//!
//! Outputs are pre-filled with a NaN sentinel (plus a guard past the end of
//! the layout): an interior element the kernel forgets to write fails the
//! comparison, and every border or guard element must still hold the
//! sentinel's exact bits afterwards.

mod common;

use common::{
    GUARD, SENTINEL, SplitMix64, assert_border_untouched, assert_close, isas_to_test, poisoned,
    random_images,
};
use streetcross::Isa;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::conv2d::{Conv2dArgs, Conv2dShape, ImageLayout, PackedConv2d, conv2d};
use streetcross::kernels::pool::{
    SeResidualArgs, global_avg_pool, max_pool_3x3_s2, max_pool_out, se_residual,
};
use streetcross::kernels::reference;
use streetcross::kernels::tile::Activation;

const ACTIVATIONS: [Activation; 5] = [
    Activation::None,
    Activation::Elu,
    Activation::Relu,
    Activation::Tanh,
    Activation::Sigmoid,
];

/// `act` of every element, by the reference activations.
fn activate(act: Activation, v: &mut [f32]) {
    match act {
        Activation::None => {}
        Activation::Tanh => reference::activation::tanh(v),
        Activation::Relu => reference::activation::relu(v),
        Activation::Elu => reference::activation::elu(v),
        Activation::Sigmoid => reference::activation::sigmoid(v),
    }
}

/// `act(x)` for one value.
fn activate1(act: Activation, x: f32) -> f32 {
    let mut v = [x];
    activate(act, &mut v);
    v[0]
}

/// The interior of `buf` in dense `[batch][h][w][c]` order.
fn interior(buf: &[f32], layout: ImageLayout) -> Vec<f32> {
    let mut out = Vec::with_capacity(layout.batch * layout.h * layout.w * layout.c);
    for b in 0..layout.batch {
        for y in 0..layout.h {
            for x in 0..layout.w {
                out.extend_from_slice(&buf[layout.pixel(b, y, x)]);
            }
        }
    }
    out
}

/// One conv call.
#[derive(Clone, Copy, Debug)]
struct Case {
    shape: Conv2dShape,
    batch: usize,
    h: usize,
    w: usize,
    in_border: usize,
    out_border: usize,
    activation: Activation,
    bias: bool,
    row_sums: bool,
}

/// Runs `case` on `isa` with every pool, checks the threads agree bit for
/// bit, and checks the output, its border and the row sums against the
/// reference.
fn run_case(isa: Isa, pools: &[ThreadPool], case: &Case, rng: &mut SplitMix64) {
    let s = case.shape;
    let weight = rng.signed_vec(s.c_out * s.c_in * s.kh * s.kw);
    let bias = case.bias.then(|| rng.signed_vec(s.c_out));
    let packed = PackedConv2d::pack(isa, s, &weight, bias.as_deref()).unwrap();
    let in_layout = ImageLayout::bordered(case.batch, case.h, case.w, s.c_in, case.in_border);
    let (input, images) = random_images(in_layout, 0.0, 0.0, rng);
    let (oh, ow) = s.out_size(case.h, case.w).expect("cases have a valid size");
    let out_layout = ImageLayout::bordered(case.batch, oh, ow, s.c_out, case.out_border);
    let sums_len = case.batch * oh * s.c_out;

    let mut results: Vec<(Vec<f32>, Vec<f32>)> = Vec::new();
    for pool in pools {
        let what = format!("{isa} t{} {case:?}", pool.threads());
        let mut output = poisoned(out_layout);
        let mut sums = vec![SENTINEL; sums_len + GUARD];
        conv2d(
            pool,
            &packed,
            Conv2dArgs {
                input: &input,
                in_layout,
                output: &mut output,
                out_layout,
                activation: case.activation,
                row_sums: case.row_sums.then_some(&mut sums[..sums_len]),
            },
        )
        .unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_border_untouched(&what, &output, out_layout);
        let sums_tail = if case.row_sums {
            &sums[sums_len..]
        } else {
            &sums[..]
        };
        assert!(
            sums_tail.iter().all(|v| v.to_bits() == SENTINEL.to_bits()),
            "{what}: row_sums written past [batch][out_h][c_out] (or without being asked)"
        );
        results.push((output, sums));
    }
    for (i, r) in results.iter().enumerate().skip(1) {
        let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(
            same(&r.0, &results[0].0) && same(&r.1, &results[0].1),
            "{isa} {case:?}: {} threads differ from {} threads",
            pools[i].threads(),
            pools[0].threads()
        );
    }

    let mut want = Vec::with_capacity(case.batch * oh * ow * s.c_out);
    for image in &images {
        let mut out = reference::conv2d::conv2d(s, image, &weight, bias.as_deref());
        activate(case.activation, &mut out.data);
        want.extend_from_slice(&out.data);
    }
    // Sums of kh*kw*c_in products of values in [-1, 1]: scale the tolerance
    // with the square root of the term count (f32 rounding grows like a
    // random walk), as tests/conv1d.rs does.
    let terms = (s.kh * s.kw * s.c_in) as f32;
    let tol = 2e-6 * terms.sqrt().max(1.0);
    let (output, sums) = &results[0];
    assert_close(
        &format!("{isa} {case:?}"),
        &interior(output, out_layout),
        &want,
        tol,
    );
    if case.row_sums {
        check_row_sums(
            &format!("{isa} {case:?}"),
            &sums[..sums_len],
            &want,
            out_layout,
            tol,
        );
    }
}

/// `sums[b][oy][o]` against the sum over `ox` of the reference output `want`
/// (`[b][oy][ox][o]`): each term may be off by `tol * max(1, |v|)`, and the
/// kernel's f32 additions add about `ow` epsilons.
fn check_row_sums(what: &str, sums: &[f32], want: &[f32], out: ImageLayout, tol: f32) {
    let (ow, c) = (out.w, out.c);
    for (row, got_row) in sums.chunks_exact(c).enumerate() {
        for (o, &got) in got_row.iter().enumerate() {
            let terms = (0..ow).map(|ox| want[(row * ow + ox) * c + o]);
            let exact: f64 = terms.clone().map(f64::from).sum();
            let scale: f64 = terms.map(|v| f64::from(v.abs().max(1.0))).sum();
            let bound = f64::from(tol + ow as f32 * f32::EPSILON) * scale;
            assert!(
                (f64::from(got) - exact).abs() <= bound,
                "{what}: row_sums[{row}][{o}] is {got} but the reference output rows sum to {exact} (bound {bound:.3e})"
            );
        }
    }
}

fn pools() -> [ThreadPool; 2] {
    [ThreadPool::new(1).unwrap(), ThreadPool::new(2).unwrap()]
}

#[test]
fn random_shapes_match_the_reference_on_every_path() {
    let pools = pools();
    let kernels = [(1, 1), (3, 3), (7, 7), (1, 3), (3, 1)];
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(0xc0_2d5eed ^ isa as u64);
        let mut cases = 0;
        while cases < 300 {
            let (kh, kw) = kernels[rng.range(0, kernels.len() - 1)];
            let pad = rng.range(0, 3);
            let case = Case {
                shape: Conv2dShape {
                    c_in: rng.range(1, 40),
                    c_out: rng.range(1, 70),
                    kh,
                    kw,
                    stride: rng.range(1, 3),
                    pad,
                },
                batch: rng.range(1, 3),
                h: rng.range(1, 20),
                w: rng.range(1, 20),
                // A third of the cases with a border wider than the padding.
                in_border: pad + [0, 0, 1, 2][rng.range(0, 3)],
                out_border: rng.range(0, 1),
                activation: ACTIVATIONS[rng.range(0, ACTIVATIONS.len() - 1)],
                bias: rng.range(0, 3) > 0,
                row_sums: rng.range(0, 3) > 0,
            };
            if case.shape.out_size(case.h, case.w).is_none() {
                continue;
            }
            run_case(isa, &pools, &case, &mut rng);
            cases += 1;
        }
    }
}

#[test]
fn tile_boundaries_match_the_reference() {
    // Output widths 1..=20 cover below, at and above every row tile (MR 4,
    // 6, 8) and their multiples; output channels around every panel width
    // (4, 16, 32) and two panels.
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(42);
        for stride in [1, 2] {
            for c_out in [1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65] {
                for ow in 1..=20 {
                    // Stride 2, pad 1: widths 2 ow - 1 and 2 ow both give ow.
                    let w = if stride == 1 { ow } else { 2 * ow - ow % 2 };
                    let case = Case {
                        shape: Conv2dShape::square(5, c_out, 3, stride, 1),
                        batch: 1,
                        h: 3,
                        w,
                        in_border: 1,
                        out_border: ow % 2,
                        activation: ACTIVATIONS[ow % ACTIVATIONS.len()],
                        bias: true,
                        row_sums: true,
                    };
                    assert_eq!(case.shape.out_size(3, w).unwrap().1, ow);
                    run_case(isa, &pools, &case, &mut rng);
                }
            }
        }
    }
}

#[test]
fn resnet50_layer_shapes_match_the_reference() {
    let pools = pools();
    // (shape, input size, input border)
    let layers = [
        (Conv2dShape::square(256, 64, 1, 1, 0), 14, 0),
        (Conv2dShape::square(64, 256, 1, 1, 0), 14, 0),
        (Conv2dShape::square(64, 64, 3, 1, 1), 14, 1),
        (Conv2dShape::square(128, 128, 3, 2, 1), 14, 1),
        (Conv2dShape::square(256, 512, 1, 2, 0), 14, 0),
        (Conv2dShape::square(3, 64, 7, 2, 3), 32, 3),
    ];
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(50);
        for (i, &(shape, size, in_border)) in layers.iter().enumerate() {
            let case = Case {
                shape,
                batch: 1 + i % 2,
                h: size,
                w: size,
                in_border,
                out_border: 1,
                activation: Activation::Elu,
                bias: true,
                row_sums: true,
            };
            run_case(isa, &pools, &case, &mut rng);
        }
    }
}

/// The error of a conv call that must fail, with the output checked
/// untouched.
fn conv_error(
    conv: &PackedConv2d,
    input_len: usize,
    in_layout: ImageLayout,
    output_len: usize,
    out_layout: ImageLayout,
    sums_len: Option<usize>,
) -> String {
    let pool = ThreadPool::new(2).unwrap();
    let input = vec![0.0f32; input_len];
    let mut output = vec![SENTINEL; output_len];
    let mut sums = vec![SENTINEL; sums_len.unwrap_or(0)];
    let result = conv2d(
        &pool,
        conv,
        Conv2dArgs {
            input: &input,
            in_layout,
            output: &mut output,
            out_layout,
            activation: Activation::None,
            row_sums: sums_len.map(|_| &mut sums[..]),
        },
    );
    assert!(
        output
            .iter()
            .chain(&sums)
            .all(|v| v.to_bits() == SENTINEL.to_bits()),
        "a failed call wrote its output"
    );
    match result {
        Ok(()) => panic!("conv2d accepted {in_layout:?} -> {out_layout:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_conv_calls_are_errors_not_panics() {
    let shape = Conv2dShape::square(3, 5, 3, 2, 1);
    let weight = vec![0.5f32; 5 * 3 * 3 * 3];
    let expect = |err: String, needle: &str| {
        assert!(err.contains(needle), "expected {needle:?} in: {err}");
    };

    // Packing.
    for isa in Isa::ALL {
        let packed = PackedConv2d::pack(isa, shape, &weight, None);
        if !isa.is_available() {
            expect(packed.unwrap_err().to_string(), "not supported");
        }
    }
    let pack_err = |shape, weight: &[f32], bias: Option<&[f32]>| {
        PackedConv2d::pack(Isa::Scalar, shape, weight, bias)
            .unwrap_err()
            .to_string()
    };
    expect(pack_err(shape, &weight[1..], None), "weight has 134 values");
    expect(pack_err(shape, &weight, Some(&[0.0; 4])), "bias Some(4)");
    expect(
        pack_err(Conv2dShape::square(3, 5, 3, 0, 1), &weight, None),
        "degenerate",
    );
    expect(
        pack_err(Conv2dShape::square(0, 5, 3, 1, 1), &[], None),
        "degenerate",
    );

    let conv = PackedConv2d::pack(Isa::detect(), shape, &weight, None).unwrap();
    // 9x9 in, pad 1, stride 2 -> 5x5.
    let il = ImageLayout::bordered(2, 9, 9, 3, 1);
    let ol = ImageLayout::dense(2, 5, 5, 5);
    let (il_len, ol_len) = (il.buffer_len(), ol.buffer_len());
    // The good call works, so every failure below is the one change.
    let pool = ThreadPool::new(1).unwrap();
    let mut out = vec![0.0; ol_len];
    let mut sums = vec![0.0; 2 * 5 * 5];
    conv2d(
        &pool,
        &conv,
        Conv2dArgs {
            input: &vec![0.0; il_len],
            in_layout: il,
            output: &mut out,
            out_layout: ol,
            activation: Activation::None,
            row_sums: Some(&mut sums),
        },
    )
    .unwrap();

    let wrong_c_in = ImageLayout { c: 4, ..il };
    expect(
        conv_error(&conv, wrong_c_in.buffer_len(), wrong_c_in, ol_len, ol, None),
        "input has 4 channels, conv wants 3",
    );
    let wrong_c_out = ImageLayout { c: 6, ..ol };
    expect(
        conv_error(
            &conv,
            il_len,
            il,
            wrong_c_out.buffer_len(),
            wrong_c_out,
            None,
        ),
        "output has 6 channels, conv makes 5",
    );
    let no_border = ImageLayout { border: 0, ..il };
    expect(
        conv_error(&conv, il_len, no_border, ol_len, ol, None),
        "input border 0 is less than the padding 1",
    );
    let too_big = ImageLayout { h: 6, ..ol };
    expect(
        conv_error(&conv, il_len, il, too_big.buffer_len(), too_big, None),
        "output is 6x5, a 9x9 input gives Some((5, 5))",
    );
    let other_batch = ImageLayout { batch: 1, ..ol };
    expect(
        conv_error(&conv, il_len, il, ol_len, other_batch, None),
        "batch differ",
    );
    expect(
        conv_error(&conv, il_len - 1, il, ol_len, ol, None),
        "input buffer shorter than its layout",
    );
    expect(
        conv_error(&conv, il_len, il, ol_len - 1, ol, None),
        "output buffer shorter than its layout",
    );
    expect(
        conv_error(&conv, il_len, il, ol_len, ol, Some(2 * 5 * 5 - 1)),
        "row_sums shorter than [batch][out_h][c_out]",
    );
    // A kernel larger than the padded image has no output size.
    let big = PackedConv2d::pack(
        Isa::Scalar,
        Conv2dShape::square(3, 5, 7, 1, 0),
        &vec![0.0; 5 * 3 * 49],
        None,
    )
    .unwrap();
    let small = ImageLayout::dense(1, 3, 3, 3);
    let out1 = ImageLayout::dense(1, 1, 1, 5);
    expect(
        conv_error(&big, small.buffer_len(), small, 5, out1, None),
        "a 3x3 input gives None",
    );
    // Every problem is reported, not only the first.
    let err = conv_error(&conv, 0, wrong_c_in, 0, wrong_c_out, Some(0));
    for needle in [
        "input has 4",
        "output has 6",
        "input buffer",
        "output buffer",
        "row_sums",
    ] {
        expect(err.clone(), needle);
    }
}

#[test]
fn max_pool_matches_the_reference() {
    // All inputs negative, so reading the zero border (or padding with 0)
    // would win the max somewhere on every edge.
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(3);
        for h in 1..=9 {
            for w in 1..=9 {
                for (c, in_border, out_border) in [
                    (1, 0, 0),
                    (3, 1, 0),
                    (8, 0, 1),
                    (13, 1, 1),
                    (17, 2, 0),
                    (33, 1, 2),
                ] {
                    let il = ImageLayout::bordered(2, h, w, c, in_border);
                    let (input, images) = random_images(il, -2.0, 0.0, &mut rng);
                    let (oh, ow) = max_pool_out(h, w);
                    let ol = ImageLayout::bordered(2, oh, ow, c, out_border);
                    let want: Vec<f32> = images
                        .iter()
                        .flat_map(|im| reference::conv2d::max_pool_3x3_s2(im).data)
                        .collect();
                    assert_eq!(want.len(), ol.batch * oh * ow * c);
                    for pool in &pools {
                        let what = format!("{isa} t{} {il:?} -> {ol:?}", pool.threads());
                        let mut output = poisoned(ol);
                        max_pool_3x3_s2(pool, isa, &input, il, &mut output, ol)
                            .unwrap_or_else(|e| panic!("{what}: {e}"));
                        assert_border_untouched(&what, &output, ol);
                        let got = interior(&output, ol);
                        if let Some(i) = (0..want.len()).find(|&i| got[i] != want[i]) {
                            panic!(
                                "{what}: element {i} is {} but the reference max is {}",
                                got[i], want[i]
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn global_avg_pool_matches_the_reference() {
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(4);
        for (h, w, c, border) in [
            (1, 1, 1, 0),
            (1, 3, 7, 1),
            (2, 3, 8, 0),
            (7, 7, 9, 1),
            (5, 9, 31, 2),
            (14, 14, 17, 0),
            (7, 7, 2048, 0),
        ] {
            let layout = ImageLayout::bordered(3, h, w, c, border);
            let (input, images) = random_images(layout, 0.5, 0.0, &mut rng);
            let want: Vec<f32> = images
                .iter()
                .flat_map(reference::conv2d::global_avg_pool)
                .collect();
            let tol = 2e-6 * ((h * w) as f32).sqrt().max(1.0);
            for pool in &pools {
                let what = format!("{isa} t{} {layout:?}", pool.threads());
                let mut output = vec![SENTINEL; 3 * c + GUARD];
                global_avg_pool(pool, isa, &input, layout, &mut output)
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                assert!(
                    output[3 * c..]
                        .iter()
                        .all(|v| v.to_bits() == SENTINEL.to_bits()),
                    "{what}: wrote past [batch][c]"
                );
                assert_close(&what, &output[..3 * c], &want, tol);
            }
        }
    }
}

#[test]
fn se_residual_matches_a_plain_loop() {
    let pools = pools();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(5);
        for (i, &c) in [1, 3, 7, 8, 9, 17, 33, 69].iter().enumerate() {
            for (j, &activation) in ACTIVATIONS.iter().enumerate() {
                let write_y = (i + j) % 2 == 0;
                let (batch, h, w) = (2, 1 + i % 4, 1 + j);
                // Every buffer with its own border.
                let rl = ImageLayout::bordered(batch, h, w, c, 0);
                let sl = ImageLayout::bordered(batch, h, w, c, 1);
                let yl = ImageLayout::bordered(batch, h, w, c, 2);
                let al = ImageLayout::bordered(batch, h, w, c, 1 + i % 2);
                let (r, r_img) = random_images(rl, 0.0, 0.0, &mut rng);
                let (sc, sc_img) = random_images(sl, 0.0, 0.0, &mut rng);
                // z in (0, 1) as a sigmoid makes it; scale and shift as a
                // folded batch norm.
                let z: Vec<f32> = (0..batch * c)
                    .map(|_| 0.5 + 0.5 * rng.signed_unit())
                    .collect();
                let scale: Vec<f32> = (0..c).map(|_| 1.0 + rng.signed_unit()).collect();
                let shift = rng.signed_vec(c);

                let mut want_y = Vec::new();
                let mut want_a = Vec::new();
                for b in 0..batch {
                    for p in 0..h * w {
                        for ch in 0..c {
                            let k = p * c + ch;
                            let y = f64::from(sc_img[b].data[k])
                                + f64::from(r_img[b].data[k]) * f64::from(z[b * c + ch]);
                            let pre = y * f64::from(scale[ch]) + f64::from(shift[ch]);
                            want_y.push(y as f32);
                            want_a.push(activate1(activation, pre as f32));
                        }
                    }
                }

                for pool in &pools {
                    let what = format!(
                        "{isa} t{} c {c} {h}x{w} {activation:?} y {write_y}",
                        pool.threads()
                    );
                    let mut y = poisoned(yl);
                    let mut a = poisoned(al);
                    se_residual(
                        pool,
                        isa,
                        SeResidualArgs {
                            r: (&r, rl),
                            shortcut: (&sc, sl),
                            z: &z,
                            scale: &scale,
                            shift: &shift,
                            activation,
                            y: write_y.then_some((&mut y[..], yl)),
                            a: (&mut a, al),
                        },
                    )
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                    assert_border_untouched(&what, &a, al);
                    assert_close(&format!("{what}: a"), &interior(&a, al), &want_a, 4e-6);
                    if write_y {
                        assert_border_untouched(&what, &y, yl);
                        assert_close(&format!("{what}: y"), &interior(&y, yl), &want_y, 2e-6);
                    } else {
                        assert!(
                            y.iter().all(|v| v.to_bits() == SENTINEL.to_bits()),
                            "{what}: y written though not asked for"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn bad_pool_calls_are_errors_not_panics() {
    let pool = ThreadPool::new(1).unwrap();
    let isa = Isa::detect();
    let il = ImageLayout::bordered(1, 9, 8, 4, 1);
    let input = vec![0.0f32; il.buffer_len()];
    let ol = ImageLayout::dense(1, 5, 4, 4);
    let mut out = vec![0.0f32; ol.buffer_len()];
    max_pool_3x3_s2(&pool, isa, &input, il, &mut out, ol).unwrap();
    let wrong = ImageLayout { w: 5, ..ol };
    let err = max_pool_3x3_s2(&pool, isa, &input, il, &mut vec![0.0; 100], wrong).unwrap_err();
    assert!(err.to_string().contains("does not match input"), "{err}");
    let err = max_pool_3x3_s2(&pool, isa, &input[1..], il, &mut out, ol).unwrap_err();
    assert!(err.to_string().contains("input buffer shorter"), "{err}");
    let err = max_pool_3x3_s2(&pool, isa, &input, il, &mut out[1..], ol).unwrap_err();
    assert!(err.to_string().contains("output buffer shorter"), "{err}");

    let err = global_avg_pool(&pool, isa, &input, il, &mut [0.0; 3]).unwrap_err();
    assert!(err.to_string().contains("output shorter"), "{err}");
    let empty = ImageLayout::dense(1, 0, 0, 4);
    let err = global_avg_pool(&pool, isa, &[], empty, &mut [0.0; 4]).unwrap_err();
    assert!(err.to_string().contains("empty image"), "{err}");

    let l = ImageLayout::dense(1, 2, 2, 4);
    let buf = vec![0.0f32; l.buffer_len()];
    let mut a = vec![0.0f32; l.buffer_len()];
    let err = se_residual(
        &pool,
        isa,
        SeResidualArgs {
            r: (&buf, l),
            shortcut: (&buf, ImageLayout { c: 3, ..l }),
            z: &[0.0; 3],
            scale: &[0.0; 4],
            shift: &[0.0; 4],
            activation: Activation::None,
            y: None,
            a: (&mut a[1..], l),
        },
    )
    .unwrap_err()
    .to_string();
    for needle in ["shortcut layout", "a buffer shorter", "z, scale or shift"] {
        assert!(err.contains(needle), "expected {needle:?} in: {err}");
    }
}

#[test]
fn max_pool_of_an_empty_image_is_an_error() {
    // `max_pool_3x3_s2` rejects `in_layout.h == 0`, but only after calling
    // `max_pool_out(0, _)`, whose `h + 2 - 3` must not underflow first.
    let pool = ThreadPool::new(1).unwrap();
    for (h, w) in [(0, 0), (0, 5), (5, 0)] {
        let empty = ImageLayout::dense(1, h, w, 4);
        let out = ImageLayout::dense(1, 1, 1, 4);
        let err = max_pool_3x3_s2(&pool, Isa::Scalar, &[], empty, &mut [0.0; 4], out)
            .expect_err("an empty image has no max-pool");
        assert!(err.to_string().contains("does not match input"), "{err}");
    }
}
