//! Vector math on every kernel path against the std-based reference.
//!
//! Element-wise ops are checked in ULP (with an absolute floor only where the
//! op is ill-conditioned or the result is subnormal), softmax in mixed
//! abs/rel. Paths the CPU lacks are reported on stderr as skipped, and their
//! kernels must refuse to run.

use std::io::Write;

use streetcross::kernels::reference::activation as reference;
use streetcross::kernels::simd::{Scalar, Simd};
use streetcross::kernels::vmath;
use streetcross::{Error, Isa, Result};

/// Written past the test harness's capture so a skip is always visible.
fn note(msg: &str) {
    let _ = writeln!(std::io::stderr(), "{msg}");
}

/// The paths this CPU runs; prints one skip line for each other path.
fn paths(test: &str) -> Vec<Isa> {
    Isa::ALL
        .into_iter()
        .filter(|isa| {
            let ok = isa.is_available();
            if !ok {
                note(&format!("{test}: skipping {isa}: CPU lacks it"));
            }
            ok
        })
        .collect()
}

/// Distance in representable f32 between `a` and `b`; `-0 == +0`, two NaNs
/// agree, NaN against a number is as far as it gets.
fn ulp_diff(a: f32, b: f32) -> u64 {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => return 0,
        (true, false) | (false, true) => return u64::MAX,
        _ => {}
    }
    // Maps the bit patterns onto a line on which adjacent floats differ by 1.
    let key = |x: f32| -> i64 {
        let bits = i64::from(x.to_bits() & 0x7fff_ffff);
        if x.is_sign_negative() { -bits } else { bits }
    };
    key(a).abs_diff(key(b))
}

/// Tolerance of one op: within `ulp` of the reference, or within `abs` of
/// it, or within `rel * |reference|`.
#[derive(Clone, Copy, Debug)]
struct Tol {
    ulp: u64,
    abs: f32,
    rel: f32,
}

impl Tol {
    /// Only `ulp`, plus an absolute `f32::MIN_POSITIVE` so that a subnormal
    /// true result may come out as 0.
    const fn ulp(ulp: u64) -> Tol {
        Tol {
            ulp,
            abs: f32::MIN_POSITIVE,
            rel: 0.0,
        }
    }

    fn accepts(self, got: f32, want: f32) -> bool {
        let d = (got - want).abs();
        ulp_diff(got, want) <= self.ulp || d <= self.abs || d <= self.rel * want.abs()
    }
}

/// One element-wise kernel, its reference, and how close they must be.
struct ElementOp {
    name: &'static str,
    fast: fn(Isa, &mut [f32]) -> Result<()>,
    reference: fn(&mut [f32]),
    tol: Tol,
}

/// The element-wise kernels under test, with their tolerances in ULP of the
/// reference. Each absolute floor is `f32::MIN_POSITIVE`: it only lets a
/// subnormal true result come out as 0 (exp and sigmoid flush below
/// `ln(f32::MIN_POSITIVE)`).
///
/// - exp: 2 ULP.
/// - tanh: 3 ULP (the exp-based branch just above 0.625 costs most).
/// - sigmoid: 3 ULP.
/// - elu: 3 ULP, including the expm1 series near 0.
/// - relu: exact.
const OPS: [ElementOp; 5] = [
    ElementOp {
        name: "exp",
        fast: vmath::exp_inplace,
        reference: reference::exp,
        tol: Tol::ulp(2),
    },
    ElementOp {
        name: "tanh",
        fast: vmath::tanh_inplace,
        reference: reference::tanh,
        tol: Tol::ulp(3),
    },
    ElementOp {
        name: "sigmoid",
        fast: vmath::sigmoid_inplace,
        reference: reference::sigmoid,
        tol: Tol::ulp(3),
    },
    ElementOp {
        name: "elu",
        fast: vmath::elu_inplace,
        reference: reference::elu,
        tol: Tol::ulp(3),
    },
    ElementOp {
        name: "relu",
        fast: vmath::relu_inplace,
        reference: reference::relu,
        tol: Tol {
            ulp: 0,
            abs: 0.0,
            rel: 0.0,
        },
    },
];

/// Values where something changes: zeros, tiny, range limits, branch
/// thresholds, overflow, infinities, NaN.
fn special_values() -> Vec<f32> {
    let mut v = vec![
        0.0,
        -0.0,
        1e-30,
        -1e-30,
        1e-40,
        -1e-40,
        f32::MIN_POSITIVE,
        -f32::MIN_POSITIVE,
        f32::EPSILON,
        f32::MAX,
        f32::MIN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        -f32::NAN,
        f32::from_bits(0x7f80_0001),
        f32::from_bits(0xffc0_1234),
    ];
    for m in [
        0.5, 0.625, 1.0, 9.0, 10.0, 16.0, 44.0, 87.0, 87.3, 87.33, 87.336_54, 87.34, 88.0, 88.37,
        88.4, 88.7, 88.72, 88.722_83, 88.722_84, 88.73, 89.0, 100.0, 104.0, 1e10,
    ] {
        v.push(m);
        v.push(-m);
    }
    v
}

/// Dense inputs: every 1e-3 in [-20, 20], every 1e-2 over the whole range of
/// exp, a few thousand ulps either side of each branch threshold, one in
/// 4096 of all bit patterns (every magnitude, many NaN payloads), and the
/// special values.
fn sweep() -> Vec<f32> {
    let mut v: Vec<f32> = (-20_000..=20_000)
        .map(|i| (i as f64 * 1e-3) as f32)
        .collect();
    v.extend((-10_500..=9_000).map(|i| (i as f64 * 1e-2) as f32));
    for t in [0.5f32, 0.625, 88.722_83, 87.336_54] {
        for sign in [1.0f32, -1.0] {
            let c = (t * sign).to_bits();
            v.extend((0..4_000u32).map(|k| f32::from_bits(c - 2_000 + k)));
        }
    }
    v.extend((0..1u64 << 20).map(|i| f32::from_bits((i << 12) as u32)));
    v.extend(special_values());
    v
}

/// Largest error of one op on one path: in ULP and absolute, with the input.
#[derive(Default)]
struct MaxErr {
    ulp: u64,
    ulp_at: f32,
    rel: f32,
    rel_at: f32,
    abs: f32,
    abs_at: f32,
}

impl MaxErr {
    fn record(&mut self, x: f32, got: f32, want: f32) {
        if !want.is_finite() || !got.is_finite() {
            return;
        }
        let u = ulp_diff(got, want);
        // Subnormal results are checked by the absolute floor; their ULP
        // count says nothing about accuracy.
        if want.abs() >= f32::MIN_POSITIVE && u > self.ulp {
            self.ulp = u;
            self.ulp_at = x;
        }
        let a = (got - want).abs();
        if want.abs() >= f32::MIN_POSITIVE && a / want.abs() > self.rel {
            self.rel = a / want.abs();
            self.rel_at = x;
        }
        if a > self.abs {
            self.abs = a;
            self.abs_at = x;
        }
    }
}

impl MaxErr {
    fn summary(&self) -> String {
        format!(
            "max {} ulp (x = {:e}), rel {:.2e} (x = {:e}), abs {:.2e} (x = {:e})",
            self.ulp, self.ulp_at, self.rel, self.rel_at, self.abs, self.abs_at
        )
    }
}

fn check_op(op: &ElementOp, isa: Isa, input: &[f32]) -> MaxErr {
    let mut got = input.to_vec();
    (op.fast)(isa, &mut got).unwrap();
    let mut want = input.to_vec();
    (op.reference)(&mut want);
    let mut err = MaxErr::default();
    for ((&x, &g), &w) in input.iter().zip(&got).zip(&want) {
        assert!(
            op.tol.accepts(g, w),
            "{} on {isa}: x = {x:e} ({:#010x}): got {g:e}, want {w:e}, {} ulp, tol {:?}",
            op.name,
            x.to_bits(),
            ulp_diff(g, w),
            op.tol,
        );
        err.record(x, g, w);
    }
    err
}

#[test]
fn element_ops_match_reference_on_dense_sweep() {
    let input = sweep();
    for isa in paths("element_ops_match_reference_on_dense_sweep") {
        for op in &OPS {
            let e = check_op(op, isa, &input);
            note(&format!("{:>7} {isa:>6}: {}", op.name, e.summary()));
        }
    }
}

/// `expm1_v` has no slice kernel of its own: drive it through a splatted
/// register. Near 0 is where `exp(x) - 1` would fail.
#[test]
fn expm1_matches_std_near_zero_and_beyond() {
    fn run<S: Simd>(s: S, name: &str, input: &[f32]) {
        let tol = Tol::ulp(3);
        // Reported apart: |x| < 0.5 (the series) and the rest (exp - 1).
        let (mut near, mut far) = (MaxErr::default(), MaxErr::default());
        for &x in input {
            let got = s.reduce_max(vmath::expm1_v(s, s.splat(x)));
            let want = x.exp_m1();
            assert!(
                tol.accepts(got, want),
                "expm1 on {name}: x = {x:e}: got {got:e}, want {want:e}"
            );
            let err = if x.abs() < 0.5 { &mut near } else { &mut far };
            err.record(x, got, want);
        }
        note(&format!("  expm1 {name:>6} |x| < 0.5: {}", near.summary()));
        note(&format!("  expm1 {name:>6} |x| >= 0.5: {}", far.summary()));
    }
    let mut input: Vec<f32> = (-20_000..=20_000)
        .map(|i| (i as f64 * 1e-3) as f32)
        .collect();
    input.extend((-3_000..=3_000).map(|i| (i as f64 * 1e-6) as f32));
    input.extend((1..200).flat_map(|k| [2f32.powi(-k), -(2f32.powi(-k))]));
    input.extend(special_values());
    for isa in paths("expm1_matches_std_near_zero_and_beyond") {
        match isa {
            Isa::Scalar => run(Scalar, "scalar", &input),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => run(
                streetcross::kernels::simd::Avx2::new().unwrap(),
                "avx2",
                &input,
            ),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => run(
                streetcross::kernels::simd::Avx512::new().unwrap(),
                "avx512",
                &input,
            ),
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("{isa} is never available off x86-64"),
        }
    }
}

/// Lengths 0..=70 cross every multiple of 8 and 16: the tail must give the
/// same bits as the body and must not touch memory outside the slice.
#[test]
fn element_ops_handle_every_tail_length() {
    const GUARD: usize = 19;
    const MAX_LEN: usize = 70;
    let sentinel = f32::from_bits(0x7fc0_dead);
    let mut state = 0x2545_f491_u32;
    let values: Vec<f32> = (0..MAX_LEN)
        .map(|_| {
            // xorshift32: fixed seed, values in [-12, 12).
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state as f32 / u32::MAX as f32) * 24.0 - 12.0
        })
        .collect();
    for isa in paths("element_ops_handle_every_tail_length") {
        for op in &OPS {
            let mut full = values.clone();
            (op.fast)(isa, &mut full).unwrap();
            let mut want = values.clone();
            (op.reference)(&mut want);
            for len in 0..=MAX_LEN {
                let mut buf = vec![sentinel; GUARD + len + GUARD];
                buf[GUARD..GUARD + len].copy_from_slice(&values[..len]);
                (op.fast)(isa, &mut buf[GUARD..GUARD + len]).unwrap();
                for (i, &g) in buf[GUARD..GUARD + len].iter().enumerate() {
                    assert_eq!(
                        g.to_bits(),
                        full[i].to_bits(),
                        "{} on {isa}, len {len}, index {i}: tail and body differ",
                        op.name
                    );
                    assert!(
                        op.tol.accepts(g, want[i]),
                        "{} on {isa}, len {len}",
                        op.name
                    );
                }
                let outside = buf[..GUARD].iter().chain(&buf[GUARD + len..]);
                assert!(
                    outside
                        .into_iter()
                        .all(|g| g.to_bits() == sentinel.to_bits()),
                    "{} on {isa}, len {len}: wrote outside the slice",
                    op.name
                );
            }
        }
    }
}

#[test]
fn element_ops_keep_their_ranges_and_nan() {
    let input = sweep();
    for isa in paths("element_ops_keep_their_ranges_and_nan") {
        let run = |f: fn(Isa, &mut [f32]) -> Result<()>| {
            let mut y = input.clone();
            f(isa, &mut y).unwrap();
            y
        };
        let (e, t, s, l, r) = (
            run(vmath::exp_inplace),
            run(vmath::tanh_inplace),
            run(vmath::sigmoid_inplace),
            run(vmath::elu_inplace),
            run(vmath::relu_inplace),
        );
        for (i, &x) in input.iter().enumerate() {
            if x.is_nan() {
                for (name, y) in [("exp", e[i]), ("tanh", t[i]), ("sigmoid", s[i])] {
                    assert!(y.is_nan(), "{name} on {isa}: NaN in, {y} out");
                }
                for (name, y) in [("elu", l[i]), ("relu", r[i])] {
                    assert!(y.is_nan(), "{name} on {isa}: NaN in, {y} out");
                }
                continue;
            }
            let ctx = format!("on {isa} at x = {x:e}");
            assert!(e[i] >= 0.0, "exp {ctx}: {}", e[i]);
            assert!((-1.0..=1.0).contains(&t[i]), "tanh {ctx}: {}", t[i]);
            assert!((0.0..=1.0).contains(&s[i]), "sigmoid {ctx}: {}", s[i]);
            assert!(l[i] >= -1.0, "elu {ctx}: {}", l[i]);
            assert!(r[i] >= 0.0, "relu {ctx}: {}", r[i]);
            if x.abs() >= 9.1 {
                assert_eq!(t[i], 1f32.copysign(x), "tanh saturates {ctx}");
            }
            if x > 88.722_84 {
                assert_eq!(e[i], f32::INFINITY, "exp overflows {ctx}");
            }
            if x < -87.336_55 {
                assert_eq!(e[i], 0.0, "exp underflows {ctx}");
            }
        }
        // tanh is odd bit for bit, and keeps the sign of zero.
        let mut neg: Vec<f32> = input.iter().map(|x| -x).collect();
        vmath::tanh_inplace(isa, &mut neg).unwrap();
        for (i, (&p, &n)) in t.iter().zip(&neg).enumerate() {
            if !p.is_nan() {
                assert_eq!(
                    n.to_bits(),
                    (-p).to_bits(),
                    "tanh odd on {isa} at {:e}",
                    input[i]
                );
            }
        }
        // Non-decreasing over the sorted sweep: no step at a branch threshold.
        let mut sorted: Vec<f32> = input.iter().copied().filter(|x| !x.is_nan()).collect();
        sorted.sort_by(f32::total_cmp);
        for f in [
            vmath::exp_inplace as fn(Isa, &mut [f32]) -> Result<()>,
            vmath::tanh_inplace,
            vmath::sigmoid_inplace,
            vmath::elu_inplace,
        ] {
            let mut y = sorted.clone();
            f(isa, &mut y).unwrap();
            for w in 1..y.len() {
                assert!(
                    y[w] >= y[w - 1],
                    "not monotone on {isa} between {:e} and {:e}",
                    sorted[w - 1],
                    sorted[w]
                );
            }
        }
    }
}

/// Deterministic row data in [-span, span).
fn rows_data(len: usize, span: f32, seed: u32) -> Vec<f32> {
    let mut state = seed | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state as f32 / u32::MAX as f32) * 2.0 * span - span
        })
        .collect()
}

#[test]
fn softmax_matches_reference_and_sums_to_one() {
    const ROWS: usize = 3;
    for isa in paths("softmax_matches_reference_and_sums_to_one") {
        let mut worst = MaxErr::default();
        let mut worst_sum = 0.0f64;
        for row_len in 1..=70 {
            // Mixed abs/rel: the f32 row sum may drift by up to about
            // `row_len` half-ulps of 1, plus a few ulp from exp and the
            // scaling; the absolute floor covers subnormal probabilities.
            let tol = Tol {
                ulp: 4,
                abs: f32::MIN_POSITIVE,
                rel: (row_len + 4) as f32 * f32::EPSILON,
            };
            for span in [0.5f32, 8.0, 30.0] {
                let input = rows_data(ROWS * row_len, span, row_len as u32 * 7919);
                let mut got = input.clone();
                vmath::softmax_rows(isa, &mut got, row_len).unwrap();
                let mut want = input.clone();
                reference::softmax_rows(&mut want, row_len).unwrap();
                for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        tol.accepts(g, w),
                        "softmax on {isa}, row_len {row_len}, index {i}: got {g:e}, want {w:e}"
                    );
                    worst.record(input[i], g, w);
                }
                for row in got.chunks(row_len) {
                    let sum: f64 = row.iter().map(|&p| f64::from(p)).sum();
                    assert!(
                        (sum - 1.0).abs() <= 1e-6,
                        "softmax on {isa}: row sums to {sum}"
                    );
                    assert!(row.iter().all(|p| (0.0..=1.0).contains(p)));
                    worst_sum = worst_sum.max((sum - 1.0).abs());
                }
            }
        }
        note(&format!(
            "softmax {isa:>6}: {}, max |row sum - 1| {worst_sum:.1e}",
            worst.summary()
        ));
    }
}

#[test]
fn softmax_is_unchanged_by_adding_a_constant() {
    for isa in paths("softmax_is_unchanged_by_adding_a_constant") {
        for row_len in [1, 2, 7, 8, 9, 15, 16, 17, 33, 70] {
            // On a grid of 1/16 the shifted inputs and `x - max` are exact,
            // so the output must be identical bit for bit.
            let grid: Vec<f32> = (0..4 * row_len)
                .map(|i| ((i * 37 % 257) as f32 - 128.0) / 16.0)
                .collect();
            let mut a = grid.clone();
            vmath::softmax_rows(isa, &mut a, row_len).unwrap();
            for c in [-40.0f32, 3.0, 1000.0] {
                let mut b: Vec<f32> = grid.iter().map(|x| x + c).collect();
                vmath::softmax_rows(isa, &mut b, row_len).unwrap();
                for (p, q) in a.iter().zip(&b) {
                    assert_eq!(p.to_bits(), q.to_bits(), "softmax on {isa}, shift {c}");
                }
            }
            // Off the grid the shift rounds the inputs: equal within 1e-6.
            let raw = rows_data(4 * row_len, 10.0, 12345 + row_len as u32);
            let mut a = raw.clone();
            vmath::softmax_rows(isa, &mut a, row_len).unwrap();
            let mut b: Vec<f32> = raw.iter().map(|x| x + 0.3).collect();
            vmath::softmax_rows(isa, &mut b, row_len).unwrap();
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() <= 1e-6, "softmax on {isa}: {p} vs {q}");
            }
        }
    }
}

#[test]
fn softmax_handles_extreme_rows() {
    for isa in paths("softmax_handles_extreme_rows") {
        // Huge inputs do not overflow: the max is subtracted first.
        let mut x = [1000.0f32, 1000.0, -1000.0, 3e38, 3e38, -3e38];
        vmath::softmax_rows(isa, &mut x, 3).unwrap();
        assert_eq!(x, [0.5, 0.5, 0.0, 0.5, 0.5, 0.0], "on {isa}");
        // A NaN poisons its own row only, like the reference.
        let mut x: Vec<f32> = (0..3 * 11).map(|i| i as f32 * 0.1).collect();
        x[11 + 4] = f32::NAN;
        let mut want = x.clone();
        vmath::softmax_rows(isa, &mut x, 11).unwrap();
        reference::softmax_rows(&mut want, 11).unwrap();
        assert!(x[11..22].iter().all(|p| p.is_nan()), "on {isa}");
        assert!(want[11..22].iter().all(|p| p.is_nan()));
        assert!(
            x[..11].iter().chain(&x[22..]).all(|p| p.is_finite()),
            "on {isa}"
        );
        // A one-element row is 1.
        let mut x = [-5.0f32, 0.0, 7.5];
        vmath::softmax_rows(isa, &mut x, 1).unwrap();
        assert_eq!(x, [1.0; 3]);
    }
}

#[test]
fn softmax_rejects_bad_shapes_without_touching_data() {
    for isa in paths("softmax_rejects_bad_shapes_without_touching_data") {
        for (len, row_len) in [(7, 3), (5, 0), (0, 0), (16, 5)] {
            let before: Vec<f32> = (0..len).map(|i| i as f32).collect();
            let mut x = before.clone();
            let err = vmath::softmax_rows(isa, &mut x, row_len).unwrap_err();
            assert!(matches!(err, Error::Invalid { .. }), "{err}");
            assert_eq!(x, before);
            let mut y = before.clone();
            let err = reference::softmax_rows(&mut y, row_len).unwrap_err();
            assert!(matches!(err, Error::Invalid { .. }), "{err}");
        }
        let mut empty: [f32; 0] = [];
        vmath::softmax_rows(isa, &mut empty, 4).unwrap();
    }
}

#[test]
fn unavailable_paths_refuse_to_run() {
    let missing: Vec<Isa> = Isa::ALL.into_iter().filter(|i| !i.is_available()).collect();
    if missing.is_empty() {
        note("unavailable_paths_refuse_to_run: every path is available, nothing to check");
    }
    for isa in missing {
        let before = vec![0.25f32; 37];
        for op in &OPS {
            let mut x = before.clone();
            let err = (op.fast)(isa, &mut x).unwrap_err();
            assert!(
                matches!(err, Error::Unsupported { .. }),
                "{}: {err}",
                op.name
            );
            assert_eq!(x, before, "{} on {isa} touched the data", op.name);
        }
        let mut x = before.clone();
        let err = vmath::softmax_rows(isa, &mut x, 37).unwrap_err();
        assert!(matches!(err, Error::Unsupported { .. }), "softmax: {err}");
        assert_eq!(x, before);
        note(&format!(
            "unavailable_paths_refuse_to_run: {isa} refused as expected"
        ));
    }
}
