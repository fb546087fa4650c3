//! NCP(TLR+MP) against the PyTorch reference on two real ETH/UCY windows
//! (scene and agent frame): the first with a light image, the second
//! without, and both without; every kernel path, one and two threads; the
//! classifier input and hidden layer compared before P(cross). Then the
//! load and input errors.

mod common;

use common::{assert_close, isas_to_test, read_io};
use streetcross::Error;
use streetcross::io::weights::WeightFile;
use streetcross::kernels::{Isa, ThreadPool};
use streetcross::nets::Network;
use streetcross::nets::ia_tcnn::Trace;
use streetcross::nets::ncp::Ncp;

const TOL: f32 = 1e-4;

/// Item `b` of a `[B, ...]` tensor.
fn item(t: &streetcross::io::tensor::Tensor, b: usize) -> Vec<f32> {
    let per = t.data.len() / t.shape[0];
    t.data[b * per..(b + 1) * per].to_vec()
}

fn check_case(case: &str) {
    let io = read_io(&format!("{case}.io.safetensors"));
    let (window, mask) = (&io["window"], &io["mask"]);
    for isa in isas_to_test() {
        let net = Ncp::load(common::golden(&format!("{case}.safetensors")), isa)
            .unwrap_or_else(|e| panic!("{case}: {e}"));
        for threads in [1, 2] {
            let pool = ThreadPool::new(threads).unwrap();
            let what = format!("{case} [{isa}, {threads} thread(s)]");
            // Item 0 with its image, item 1 without, one at a time.
            let mut ws = net.workspace(1);
            for (b, image) in [(0, Some(io["image"].data.as_slice())), (1, None)] {
                let mut trace = Trace::default();
                let out = net
                    .forward_traced(
                        &pool,
                        &item(window, b),
                        &item(mask, b),
                        image,
                        &mut ws,
                        &mut trace,
                    )
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                assert_eq!(out.light.is_some(), image.is_some(), "{what}");
                if let Some(light) = out.light {
                    assert_close(
                        &format!("{what} attenet.probs"),
                        &light.probs,
                        &io["attenet.probs"].data,
                        TOL,
                    );
                }
                let p_cross = out.p_cross.to_vec();
                for name in ["trace.x", "trace.fc1"] {
                    let (_, got) = trace.get(name).expect(name);
                    assert_close(
                        &format!("{what} item {b} {name}"),
                        got,
                        &item(&io[name], b),
                        TOL,
                    );
                }
                assert_close(
                    &format!("{what} item {b} p_cross"),
                    &p_cross,
                    &[io["p_cross"].data[b]],
                    TOL,
                );
            }
            // Both items in one batch, no image.
            let mut ws = net.workspace(2);
            let out = net
                .forward(&pool, &window.data, &mask.data, None, &mut ws)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_close(
                &format!("{what} B=2 p_cross without images"),
                out.p_cross,
                &io["p_cross_no_image"].data,
                TOL,
            );
        }
    }
}

#[test]
fn ncp_scene_frame_matches_the_reference() {
    check_case("ncp_xy");
}

#[test]
fn ncp_agent_frame_matches_the_reference() {
    check_case("ncp_xy_agent");
}

#[test]
fn network_dispatch_and_decision_threshold() {
    let net = Network::load(common::golden("ncp_xy.safetensors"), Isa::Scalar).unwrap();
    assert_eq!(net.name(), "ncp");
    let Network::Ncp(n) = net else {
        panic!("not ncp")
    };
    assert_eq!(n.config().hidden, 32);
    assert_eq!(n.config().threshold, 0.5);
    // L = 4 light classes, has_image, G = 6 slots x 6 steps x 5 values.
    assert_eq!(n.input_len(), 4 + 1 + 6 * 6 * 5);
}

fn invalid(err: Error) -> Vec<String> {
    match err {
        Error::Invalid { problems, .. } => problems,
        other => panic!("expected Invalid, got {other}"),
    }
}

#[test]
fn missing_and_misshapen_tensors_are_reported_together() {
    let file = WeightFile::open(&common::golden("ncp_xy.safetensors")).unwrap();
    let config = file.config().clone();
    let mut tensors = file.into_tensors();
    tensors.remove("ncp.fc2.bias").unwrap();
    tensors.remove("tcnn.head.bias").unwrap();
    let fc1 = tensors.get_mut("ncp.fc1.weight").unwrap();
    fc1.shape = vec![32, 184];
    fc1.data.truncate(32 * 184);
    let bad = WeightFile::from_tensors("<bad ncp>", config, tensors).unwrap();
    let p = invalid(Ncp::from_weights(&bad, Isa::Scalar).unwrap_err());
    for needle in [
        "missing tensor ncp.fc2.bias",
        "missing tensor tcnn.head.bias",
        "tensor ncp.fc1.weight: shape [32, 184], expected [32, 185]",
    ] {
        assert!(p.iter().any(|x| x.contains(needle)), "{needle}: {p:#?}");
    }
}

#[test]
fn config_problems_name_the_field() {
    let file = WeightFile::open(&common::golden("ncp_xy.safetensors")).unwrap();
    let mut config = file.config().clone();
    config.remove("attenet");
    config.insert("hidden".into(), 0.into());
    config.insert("extra".into(), 1.into());
    let bad = WeightFile::from_tensors("<bad ncp>", config, file.into_tensors()).unwrap();
    let p = invalid(Ncp::from_weights(&bad, Isa::Scalar).unwrap_err());
    for needle in [
        "missing config field attenet",
        "config field hidden",
        "unknown config field extra",
    ] {
        assert!(p.iter().any(|x| x.contains(needle)), "{needle}: {p:#?}");
    }
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let io = read_io("ncp_xy.io.safetensors");
    let net = Ncp::load(common::golden("ncp_xy.safetensors"), Isa::Scalar).unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let mut ws = net.workspace(1);
    let (window, mask) = (item(&io["window"], 0), item(&io["mask"], 0));
    let short_image = vec![0.0; 10];
    assert!(matches!(
        net.forward(&pool, &window, &mask, Some(&short_image), &mut ws),
        Err(Error::Invalid { .. })
    ));
    assert!(matches!(
        net.forward(&pool, &window[1..], &mask, None, &mut ws),
        Err(Error::Invalid { .. })
    ));
    // A forest loader refuses an NCP file.
    let err =
        streetcross::nets::forest::Forest::load(common::golden("ncp_xy.safetensors")).unwrap_err();
    assert!(err.to_string().contains("not forest"), "{err}");
}

#[test]
fn inspect_summarises_the_ncp() {
    let o = common::streetcross(&["inspect", "tests/golden/ncp_xy.safetensors"]);
    let text = common::text(&o);
    assert!(o.status.success(), "{text}");
    assert!(text.contains("ncp network"), "{text}");
    assert!(text.contains("NCP classifier: 185 inputs"), "{text}");
    // run: window and mask without an image, then the image's batch must match.
    let dir = std::env::temp_dir().join(format!("ncp_run_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let io = read_io("ncp_xy.io.safetensors");
    let input = dir.join("in.safetensors");
    let (w, m) = (&io["window"], &io["mask"]);
    streetcross::io::tensor_file::write_tensors(
        &input,
        &[("window", &w.shape, &w.data), ("mask", &m.shape, &m.data)],
        None,
    )
    .unwrap();
    let output = dir.join("out.safetensors");
    let o = common::streetcross(&[
        "run",
        "--weights",
        "tests/golden/ncp_xy.safetensors",
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", common::text(&o));
    let out = streetcross::io::tensor_file::read_tensors(&output).unwrap();
    assert_close(
        "run p_cross",
        &out["p_cross"].data,
        &io["p_cross_no_image"].data,
        TOL,
    );
    assert!(out.contains_key("tcnn.mean") && !out.contains_key("attenet.probs"));
    let o = common::streetcross(&[
        "run",
        "--weights",
        "tests/golden/ncp_xy.safetensors",
        "--input",
        "tests/golden/ncp_xy.io.safetensors",
        "--output",
        output.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        common::text(&o).contains("input image has shape [1, 64, 64, 3]"),
        "{}",
        common::text(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
