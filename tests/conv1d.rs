//! The packed causal conv kernels (direct and Toom-Cook) against the naive
//! reference, on every kernel path this CPU has: seeded random shapes,
//! dilations, lengths, known-zero tails, output windows, residuals and
//! activations, plus the shapes around every register-tile boundary.

mod common;

use common::{SENTINEL, SplitMix64, assert_close, isas_to_test};
use streetcross::Isa;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::algorithm::{Conv1dAlgorithm, PackedConv1dLayer};
use streetcross::kernels::conv1d::{
    Activation, Conv1dArgs, Conv1dShape, PackedConv1d, SeqLayout, conv1d,
};
use streetcross::kernels::reference::conv1d::causal_conv1d;
use streetcross::kernels::toom_conv1d::{PackedToomConv1d, ToomBlock, ToomCost, toom_conv1d};

/// A conv packed by `algo`, run with scratch made for the call.
fn pack(
    algo: Conv1dAlgorithm,
    isa: Isa,
    shape: Conv1dShape,
    weight: &[f32],
    bias: &[f32],
) -> PackedConv1dLayer {
    algo.pack(isa, shape, weight, bias).unwrap()
}

fn run(conv: &PackedConv1dLayer, pool: &ThreadPool, args: Conv1dArgs<'_>) {
    let mut scratch = conv.scratch(args.in_layout.batch, args.in_layout.len);
    conv.run(pool, args, &mut scratch).unwrap()
}

/// One conv call and what the reference says it must produce.
struct Case {
    shape: Conv1dShape,
    batch: usize,
    len: usize,
    in_valid: usize,
    out_start: usize,
    residual: bool,
    activation: Activation,
}

impl std::fmt::Debug for Case {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.shape;
        write!(
            f,
            "c_in {} c_out {} k {} d {} batch {} len {} in_valid {} out_start {} residual {} {:?}",
            s.c_in,
            s.c_out,
            s.kernel,
            s.dilation,
            self.batch,
            self.len,
            self.in_valid,
            self.out_start,
            self.residual,
            self.activation
        )
    }
}

fn activate(a: Activation, x: f32) -> f32 {
    match a {
        Activation::None => x,
        Activation::Tanh => x.tanh(),
        Activation::Relu => x.max(0.0),
        Activation::Elu => {
            if x > 0.0 {
                x
            } else {
                x.exp_m1()
            }
        }
        Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
    }
}

fn run_case(algo: Conv1dAlgorithm, isa: Isa, pool: &ThreadPool, case: &Case, rng: &mut SplitMix64) {
    let s = case.shape;
    let weight = rng.signed_vec(s.c_out * s.c_in * s.kernel);
    let bias = rng.signed_vec(s.c_out);
    let packed = pack(algo, isa, s, &weight, &bias);

    let in_layout = SeqLayout::dense(case.batch, case.len, s.c_in);
    let out_len = case.len - case.out_start;
    let out_layout = SeqLayout::dense(case.batch, out_len, s.c_out);
    let res_layout = SeqLayout::dense(case.batch, case.len, s.c_out);
    let mut input = vec![0.0f32; in_layout.buffer_len()];
    let mut dense_inputs = Vec::new();
    for b in 0..case.batch {
        let mut seq = vec![0.0f32; case.len * s.c_in];
        for t in 0..case.in_valid {
            for c in 0..s.c_in {
                let v = rng.signed_unit();
                seq[t * s.c_in + c] = v;
                input[in_layout.index(b, t, c)] = v;
            }
        }
        dense_inputs.push(seq);
    }
    let residual: Vec<f32> = rng.signed_vec(res_layout.buffer_len());
    // Poison the output so an element the kernel forgets to write shows.
    let mut output = vec![f32::NAN; out_layout.buffer_len()];
    run(
        &packed,
        pool,
        Conv1dArgs {
            input: &input,
            in_layout,
            in_valid: case.in_valid,
            output: &mut output,
            out_layout,
            out_start: case.out_start,
            residual: case.residual.then_some((&residual[..], res_layout)),
            activation: case.activation,
        },
    );

    let mut want = Vec::with_capacity(output.len());
    for (b, seq) in dense_inputs.iter().enumerate() {
        let full = causal_conv1d(s, seq, &weight, &bias, case.len);
        for t in case.out_start..case.len {
            for o in 0..s.c_out {
                let mut y = full[t * s.c_out + o];
                if case.residual {
                    y += residual[res_layout.index(b, t, o)];
                }
                want.push(activate(case.activation, y));
            }
        }
    }
    // Sums of up to kernel*c_in products of values in [-1, 1]: scale the
    // tolerance with the square root of the term count (f32 rounding grows
    // like a random walk) relative to the 1e-4 golden bound. Toom-Cook's
    // interpolation weights (up to 2) grow the rounding a few times.
    let terms = (s.kernel * s.c_in) as f32;
    let growth = if algo == Conv1dAlgorithm::Direct {
        1.0
    } else {
        4.0
    };
    let tol = growth * 2e-6 * terms.sqrt().max(1.0);
    assert_close(&format!("{algo:?} {isa} {case:?}"), &output, &want, tol);
}

#[test]
fn random_shapes_match_the_reference_on_every_path() {
    let pool1 = ThreadPool::new(1).unwrap();
    let pool2 = ThreadPool::new(2).unwrap();
    let activations = [
        Activation::None,
        Activation::Tanh,
        Activation::Relu,
        Activation::Elu,
        Activation::Sigmoid,
    ];
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(0x5eed_c0de ^ isa as u64);
        for i in 0..300 {
            let len = rng.range(1, 60);
            let kernel = rng.range(1, 31);
            let case = Case {
                shape: Conv1dShape {
                    c_in: rng.range(1, 70),
                    c_out: rng.range(1, 70),
                    kernel,
                    dilation: rng.range(1, 5),
                },
                batch: rng.range(1, 3),
                len,
                in_valid: rng.range(0, len),
                out_start: if rng.range(0, 2) == 0 {
                    rng.range(0, len - 1)
                } else {
                    0
                },
                residual: rng.range(0, 1) == 1,
                activation: activations[rng.range(0, activations.len() - 1)],
            };
            let pool = if i % 2 == 0 { &pool1 } else { &pool2 };
            run_case(
                Conv1dAlgorithm::ALL[i / 2 % Conv1dAlgorithm::ALL.len()],
                isa,
                pool,
                &case,
                &mut rng,
            );
        }
    }
}

#[test]
fn tile_boundaries_match_the_reference() {
    // Output channels around each path's panel width (4, 16, 32) and rows
    // around each row tile (4, 6, 8), at IA-TCNN's real kernel size.
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(42);
        for c_out in [1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65, 128] {
            for len in [1, 2, 3, 5, 6, 7, 8, 9, 12, 13, 20] {
                let case = Case {
                    shape: Conv1dShape {
                        c_in: 7,
                        c_out,
                        kernel: 30,
                        dilation: 1 + len % 3,
                    },
                    batch: 2,
                    len,
                    in_valid: len,
                    out_start: 0,
                    residual: c_out % 2 == 1,
                    activation: Activation::Tanh,
                };
                for algo in Conv1dAlgorithm::ALL {
                    run_case(algo, isa, &pool, &case, &mut rng);
                }
            }
        }
    }
}

#[test]
fn many_sequences_match_the_reference() {
    // Batches around each path's row tile (4, 6, 8 rows), with taps live on
    // few steps (a short observed history, a dilated tail), where the kernel
    // tiles one step of many sequences instead of many steps of one.
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(23);
        for batch in [4, 5, 6, 7, 8, 9, 12, 13, 17, 30] {
            for (len, in_valid, dilation, out_start) in
                [(20, 8, 1, 0), (20, 20, 2, 0), (20, 20, 3, 8), (9, 3, 1, 2)]
            {
                let case = Case {
                    shape: Conv1dShape {
                        c_in: 11,
                        c_out: 21,
                        kernel: 8,
                        dilation,
                    },
                    batch,
                    len,
                    in_valid,
                    out_start,
                    residual: batch % 2 == 1,
                    activation: Activation::Tanh,
                };
                for algo in Conv1dAlgorithm::ALL {
                    run_case(algo, isa, &pool, &case, &mut rng);
                }
            }
        }
    }
}

#[test]
fn linear_layers_match_the_reference() {
    // Kernel 1 with every input step live runs a tile straight from the bias
    // to the epilogue; with a dead tail it takes the tap-by-tap path.
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(11);
        for (i, activation) in [
            Activation::None,
            Activation::Tanh,
            Activation::Relu,
            Activation::Elu,
            Activation::Sigmoid,
        ]
        .into_iter()
        .enumerate()
        {
            for (len, in_valid, out_start) in [(1, 1, 0), (12, 12, 0), (25, 25, 5), (20, 8, 0)] {
                let case = Case {
                    shape: Conv1dShape {
                        c_in: 17 + i * 40,
                        c_out: 33 + i * 50,
                        kernel: 1,
                        dilation: 1,
                    },
                    batch: 1 + i % 3,
                    len,
                    in_valid,
                    out_start,
                    residual: i % 2 == 0,
                    activation,
                };
                for algo in Conv1dAlgorithm::ALL {
                    run_case(algo, isa, &pool, &case, &mut rng);
                }
            }
        }
    }
}

#[test]
fn ia_tcnn_layer_shapes_match_the_reference() {
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(7);
        // xy, N_max 64: 192 inputs, 8 observed of 20 steps; then 128 -> 128,
        // the last layer only over the prediction steps. Pose, N_max 40: 240
        // inputs, 25 observed of 50.
        for (c_in, len, in_valid, dilation, out_start) in [
            (192, 20, 8, 1, 0),
            (128, 20, 20, 2, 0),
            (128, 20, 20, 3, 8),
            (240, 50, 25, 1, 0),
            (128, 50, 50, 2, 0),
            (128, 50, 50, 3, 25),
        ] {
            let case = Case {
                shape: Conv1dShape {
                    c_in,
                    c_out: 128,
                    kernel: 30,
                    dilation,
                },
                batch: 1,
                len,
                in_valid,
                out_start,
                residual: false,
                activation: Activation::Tanh,
            };
            for algo in Conv1dAlgorithm::ALL {
                run_case(algo, isa, &pool, &case, &mut rng);
            }
        }
    }
}

#[test]
fn output_does_not_depend_on_future_inputs() {
    // Causality: changing input step t0 changes no output before t0. The
    // direct conv never reads a later step. Toom-Cook's blocks mix steps up
    // to two ahead whose terms cancel in exact arithmetic, so there only
    // the rounding may change.
    let pool = ThreadPool::new(1).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(9);
        let shape = Conv1dShape {
            c_in: 5,
            c_out: 19,
            kernel: 30,
            dilation: 2,
        };
        let (weight, bias) = (rng.signed_vec(19 * 5 * 30), rng.signed_vec(19));
        let layout = SeqLayout::dense(1, 24, 5);
        let out_layout = SeqLayout::dense(1, 24, 19);
        let mut input = vec![0.0f32; layout.buffer_len()];
        for t in 0..24 {
            for c in 0..5 {
                input[layout.index(0, t, c)] = rng.signed_unit();
            }
        }
        for algo in Conv1dAlgorithm::ALL {
            let packed = pack(algo, isa, shape, &weight, &bias);
            let run = |input: &[f32]| {
                plain_conv(
                    &pool,
                    &packed,
                    input,
                    layout,
                    24,
                    out_layout,
                    Activation::None,
                )
            };
            let before = run(&input);
            for t0 in [0, 5, 17, 23] {
                let mut changed = input.clone();
                for t in t0..24 {
                    for c in 0..5 {
                        changed[layout.index(0, t, c)] += 10.0;
                    }
                }
                let after = run(&changed);
                let what = format!("{algo:?} {isa}: output before step {t0}");
                match algo {
                    Conv1dAlgorithm::Direct => {
                        assert_eq!(&before[..t0 * 19], &after[..t0 * 19], "{what}")
                    }
                    Conv1dAlgorithm::Toom(_) => {
                        assert_close(&what, &after[..t0 * 19], &before[..t0 * 19], 1e-4)
                    }
                }
                let (b, a) = (&before[t0 * 19..], &after[t0 * 19..]);
                let moved = b.iter().zip(a).any(|(x, y)| (x - y).abs() > 1e-2);
                assert!(moved, "{algo:?} {isa}: the change at {t0} had no effect");
            }
        }
    }
}

#[test]
fn bad_calls_are_errors_not_panics() {
    let pool = ThreadPool::new(1).unwrap();
    let shape = Conv1dShape {
        c_in: 3,
        c_out: 4,
        kernel: 5,
        dilation: 1,
    };
    assert!(PackedConv1d::pack(Isa::Scalar, shape, &[0.0; 10], &[0.0; 4]).is_err());
    let packed = PackedConv1d::pack(Isa::Scalar, shape, &[0.0; 60], &[0.0; 4]).unwrap();
    let layout = SeqLayout::dense(1, 10, 3);
    let input = vec![0.0; layout.buffer_len()];
    let mut short = vec![0.0; 5];
    let err = conv1d(
        &pool,
        &packed,
        Conv1dArgs {
            input: &input,
            in_layout: layout,
            in_valid: 10,
            output: &mut short,
            out_layout: SeqLayout::dense(1, 10, 4),
            out_start: 0,
            residual: None,
            activation: Activation::None,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("output buffer shorter"), "{err}");

    // Toom-Cook: the same checks, and scratch made for a shorter sequence.
    let block = ToomBlock::Three;
    assert!(PackedToomConv1d::pack(Isa::Scalar, shape, block, &[0.0; 10], &[0.0; 4]).is_err());
    let toom = PackedToomConv1d::pack(Isa::Scalar, shape, block, &[0.0; 60], &[0.0; 4]).unwrap();
    let mut output = vec![0.0; 40];
    fn args<'a>(input: &'a [f32], layout: SeqLayout, output: &'a mut [f32]) -> Conv1dArgs<'a> {
        Conv1dArgs {
            input,
            in_layout: layout,
            in_valid: 10,
            output,
            out_layout: SeqLayout::dense(1, 10, 4),
            out_start: 0,
            residual: None,
            activation: Activation::None,
        }
    }
    let mut scratch = toom.scratch(1, 10);
    let err = toom_conv1d(&pool, &toom, args(&input, layout, &mut short), &mut scratch);
    let err = err.unwrap_err().to_string();
    assert!(err.contains("output buffer shorter"), "{err}");
    let err = toom_conv1d(
        &pool,
        &toom,
        args(&input, layout, &mut output),
        &mut toom.scratch(1, 4),
    );
    let err = err.unwrap_err().to_string();
    assert!(err.contains("scratch too small"), "{err}");
    toom_conv1d(
        &pool,
        &toom,
        args(&input, layout, &mut output),
        &mut scratch,
    )
    .unwrap();
}

/// A call on no sequences is valid and writes nothing, on both algorithms
/// (IA-TCNN's agent frame runs one sequence per agent seen, which may be
/// none).
#[test]
fn an_empty_batch_does_nothing() {
    let pool = ThreadPool::new(2).unwrap();
    let shape = Conv1dShape {
        c_in: 6,
        c_out: 5,
        kernel: 4,
        dilation: 2,
    };
    let mut rng = SplitMix64::new(3);
    let (weight, bias) = (rng.signed_vec(5 * 6 * 4), rng.signed_vec(5));
    for algo in Conv1dAlgorithm::ALL {
        for isa in isas_to_test() {
            let packed = pack(algo, isa, shape, &weight, &bias);
            let mut output = vec![SENTINEL; 8];
            run(
                &packed,
                &pool,
                Conv1dArgs {
                    input: &[],
                    in_layout: SeqLayout::dense(0, 12, 6),
                    in_valid: 8,
                    output: &mut output,
                    out_layout: SeqLayout::dense(0, 12, 5),
                    out_start: 0,
                    residual: None,
                    activation: Activation::Tanh,
                },
            );
            assert!(
                output.iter().all(|v| v.to_bits() == SENTINEL.to_bits()),
                "{algo:?} [{isa}]"
            );
        }
    }
}

/// Taps are computed only over their live rows: input rows before step 0
/// (a layout's padding) and from `in_valid` on are never read, so NaN there
/// changes nothing. The kernel tiled by output rows failed this (it summed,
/// for a whole tile, every tap live for any of its rows).
#[test]
fn rows_outside_the_valid_input_are_never_read() {
    let pool = ThreadPool::new(1).unwrap();
    for isa in isas_to_test() {
        let mut rng = SplitMix64::new(21);
        for (kernel, dilation, len, in_valid) in [
            (30, 1, 20, 8),
            (30, 2, 50, 50),
            (5, 3, 17, 9),
            (1, 1, 20, 8),
        ] {
            let shape = Conv1dShape {
                c_in: 7,
                c_out: 37,
                kernel,
                dilation,
            };
            let (weight, bias) = (rng.signed_vec(37 * 7 * kernel), rng.signed_vec(37));
            let padded = SeqLayout {
                pad: 9,
                ..SeqLayout::dense(2, len, 7)
            };
            let out_layout = SeqLayout::dense(2, len, 37);
            let mut clean = vec![0.0f32; padded.buffer_len()];
            let mut poisoned = vec![f32::NAN; padded.buffer_len()];
            for b in 0..2 {
                for t in 0..in_valid {
                    for c in 0..7 {
                        let v = rng.signed_unit();
                        clean[padded.index(b, t, c)] = v;
                        poisoned[padded.index(b, t, c)] = v;
                    }
                }
            }
            for algo in Conv1dAlgorithm::ALL {
                let packed = pack(algo, isa, shape, &weight, &bias);
                let run = |input: &[f32]| {
                    plain_conv(
                        &pool,
                        &packed,
                        input,
                        padded,
                        in_valid,
                        out_layout,
                        Activation::Tanh,
                    )
                };
                let (want, got) = (run(&clean), run(&poisoned));
                assert!(
                    got.iter().all(|v| v.is_finite()),
                    "{algo:?} {isa}: k {kernel} d {dilation}: a NaN outside [0, {in_valid}) \
                     reached the output"
                );
                assert_eq!(want, got, "{algo:?} {isa}: k {kernel} d {dilation}");
            }
        }
    }
}

/// `conv` on `input` from step 0, without residual: the output buffer.
fn plain_conv(
    pool: &ThreadPool,
    conv: &PackedConv1dLayer,
    input: &[f32],
    in_layout: SeqLayout,
    in_valid: usize,
    out_layout: SeqLayout,
    activation: Activation,
) -> Vec<f32> {
    let mut out = vec![0.0f32; out_layout.buffer_len()];
    run(
        conv,
        pool,
        Conv1dArgs {
            input,
            in_layout,
            in_valid,
            output: &mut out,
            out_layout,
            out_start: 0,
            residual: None,
            activation,
        },
    );
    out
}

#[test]
fn toom_cost_counts_live_block_pairs() {
    // IA-TCNN's layers, as (c_in, len, in_valid, dilation, out_start), with
    // the live taps of the direct conv and the points times the live (block,
    // chunk) pairs of Toom-Cook by blocks of 3 and of 4, per c_in * c_out;
    // counted by hand from the geometry. Then the choice at one sequence a
    // call: the xy layers are short, so their transformed weights are read
    // for few products, and only the first layer gains; the last layers
    // lose most of their pairs at the window's edges. (Pose's last layer is
    // a tie on AVX2, 128 against 132 us for Toom-Cook 3; Zen 4 measured
    // Toom-Cook 3 there about 10% faster.)
    use ToomBlock::Four;
    for ((c_in, len, in_valid, dilation, out_start), (direct, three, four), choice) in [
        ((192, 20, 8, 1, 0), (132, 90, 63), Some(Four)),
        ((128, 20, 20, 2, 0), (110, 100, 84), None),
        ((128, 20, 20, 3, 8), (62, 90, 63), None),
        ((240, 50, 25, 1, 0), (740, 445, 385), Some(Four)),
        ((128, 50, 50, 2, 0), (650, 450, 392), Some(Four)),
        ((128, 50, 50, 3, 25), (325, 270, 294), None),
    ] {
        let shape = Conv1dShape {
            c_in,
            c_out: 128,
            kernel: 30,
            dilation,
        };
        let cost = ToomCost::of(shape, len, in_valid, out_start);
        let mac = (c_in * 128) as u64;
        assert_eq!(
            (cost.direct.macs, cost.three.macs, cost.four.macs),
            (direct * mac, three * mac, four * mac),
            "{shape:?}"
        );
        assert_eq!(
            (cost.direct.weights, cost.three.weights, cost.four.weights),
            (30 * mac, 50 * mac, 56 * mac),
            "{shape:?}"
        );
        assert_eq!(cost.choice(1), choice, "{shape:?}");
        let algorithm = choice.map_or(Conv1dAlgorithm::Direct, Conv1dAlgorithm::Toom);
        assert_eq!(Conv1dAlgorithm::choose(&cost, 1), algorithm, "{shape:?}");
    }
}

#[test]
fn toom_cost_weighs_the_sequences_of_a_call() {
    // As measured on AVX2 (`inspect --calibrate`, 1 thread): at 64 windows
    // xy's first layer still gains by Toom-Cook 4 (3.0 against 4.9 ms) and
    // its second stays direct (2.9 against 3.0), the weights now read for
    // many products; the shipped agent-frame layers (64 filters, kernel 8)
    // stay direct at any number of agents, their transforms costing more
    // than the multiply-adds they save (188 against 167 us on the first at
    // 30 agents).
    let layer = |c_in, c_out, kernel, dilation| Conv1dShape {
        c_in,
        c_out,
        kernel,
        dilation,
    };
    for (shape, (len, in_valid, out_start), sequences, choice) in [
        (
            layer(192, 128, 30, 1),
            (20, 8, 0),
            64,
            Some(ToomBlock::Four),
        ),
        (layer(128, 128, 30, 2), (20, 20, 0), 64, None),
        (layer(128, 128, 30, 3), (20, 20, 8), 64, None),
        (layer(24, 64, 8, 1), (20, 8, 0), 1, None),
        (layer(24, 64, 8, 1), (20, 8, 0), 30, None),
        (layer(64, 64, 8, 2), (20, 20, 0), 30, None),
        (layer(64, 64, 8, 2), (20, 20, 0), 80, None),
    ] {
        let cost = ToomCost::of(shape, len, in_valid, out_start);
        assert_eq!(cost.choice(sequences), choice, "{shape:?} x {sequences}");
        assert_eq!(cost.direct.transformed, 0);
        assert!(cost.three.transformed > 0 && cost.four.transformed > 0);
    }
}
