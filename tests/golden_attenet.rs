//! AtteNet against the PyTorch reference: a small config whose every unit
//! is a projection unit, and a deeper one with identity units, odd spatial
//! sizes, a 3-class head and f16 weights; batch 1 and 2, every kernel path
//! this CPU has, one and two threads, compared stage by stage in order.

mod common;

use common::{assert_close, first_of_batch, isas_to_test, read_io};
use streetcross::kernels::ThreadPool;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::ia_tcnn::Trace;

const TOL: f32 = 1e-4;

fn check_case(case: &str) {
    let io = read_io(&format!("{case}.io.safetensors"));
    let batch = io["image"].shape[0];
    // Trace tensors in execution order: the stem, the units, F5, the pool.
    let mut order: Vec<&str> = vec!["trace.stem"];
    let mut units: Vec<&String> = io
        .keys()
        .filter(|k| k.starts_with("trace.stages."))
        .collect();
    units.sort_by_key(|k| {
        let mut it = k["trace.stages.".len()..]
            .split('.')
            .map(|n| n.parse::<usize>().unwrap());
        (it.next(), it.next())
    });
    order.extend(units.iter().map(|s| s.as_str()));
    order.extend(["trace.f5", "trace.pool"]);
    for isa in isas_to_test() {
        let net = Attenet::load(common::golden(&format!("{case}.safetensors")), isa)
            .unwrap_or_else(|e| panic!("{case}: {e}"));
        for threads in [1, 2] {
            let pool = ThreadPool::new(threads).unwrap();
            for b in [1, batch] {
                let what = format!("{case} [{isa}, {threads} thread(s), B={b}]");
                let image = first_of_batch(&io["image"], b);
                let mut ws = net.workspace(b);
                let mut trace = Trace::default();
                let out = net
                    .forward_traced(&pool, &image, &mut ws, &mut trace)
                    .unwrap_or_else(|e| panic!("{what}: {e}"))
                    .clone();
                for name in &order {
                    let (shape, got) = trace
                        .get(name)
                        .unwrap_or_else(|| panic!("{what}: no {name}"));
                    let want = &io[*name];
                    assert_eq!(&shape[1..], &want.shape[1..], "{what}: {name} shape");
                    assert_close(
                        &format!("{what} {name}"),
                        got,
                        &first_of_batch(want, b),
                        TOL,
                    );
                }
                for (name, got) in [
                    ("logits", &out.logits),
                    ("probs", &out.probs),
                    ("features", &out.features),
                ] {
                    assert_close(
                        &format!("{what} {name}"),
                        got,
                        &first_of_batch(&io[name], b),
                        TOL,
                    );
                }
                // Without the trace, identity-unit inputs that nobody reads
                // are not stored; the outputs must not change.
                let fast = net.forward(&pool, &image, &mut ws).unwrap();
                assert_close(
                    &format!("{what} untraced logits"),
                    &fast.logits,
                    &out.logits,
                    TOL,
                );
                assert_close(
                    &format!("{what} untraced features"),
                    &fast.features,
                    &out.features,
                    TOL,
                );
                for i in 0..b {
                    let row = &fast.probs[i * out.classes.len()..(i + 1) * out.classes.len()];
                    assert!(
                        (row.iter().sum::<f32>() - 1.0).abs() < 1e-5,
                        "{what}: probs sum to 1"
                    );
                }
            }
        }
    }
}

#[test]
fn attenet_small_projection_units() {
    check_case("attenet_small");
}

#[test]
fn attenet_deep_identity_units_odd_sizes_f16() {
    check_case("attenet_deep");
}

#[test]
fn wrong_image_size_is_an_error() {
    let net = Attenet::load(
        common::golden("attenet_small.safetensors"),
        streetcross::Isa::Scalar,
    )
    .unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let mut ws = net.workspace(1);
    let err = net.forward(&pool, &[0.0; 10], &mut ws).unwrap_err();
    assert!(
        err.to_string().contains("expected [B=1, 64, 64, 3]"),
        "{err}"
    );
    let mut nan = vec![0.0; 64 * 64 * 3];
    nan[100] = f32::NAN;
    let err = net.forward(&pool, &nan, &mut ws).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
}
