//! Conv algorithms chosen by timing on this CPU (`Selection::Measure`):
//! every candidate is timed, the network built from the fastest still
//! matches the PyTorch goldens, and `inspect --calibrate` reports it.

mod common;

use common::{assert_close, first_of_batch, read_io, streetcross, text};
use streetcross::Isa;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::algorithm::Conv1dAlgorithm;
use streetcross::kernels::calibrate::Selection;
use streetcross::nets::Network;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::ia_tcnn::IaTcnn;

const TOL: f32 = 1e-4;

#[test]
fn measured_ia_tcnn_matches_the_golden() {
    let isa = Isa::selected().unwrap();
    for case in ["ia_tcnn_pose", "ia_tcnn_xy_agent", "ia_drestcnn_xy"] {
        let io = read_io(&format!("{case}.io.safetensors"));
        let file = streetcross::io::weights::WeightFile::open(&common::golden(&format!(
            "{case}.safetensors"
        )))
        .unwrap();
        for threads in [1, 2] {
            let pool = ThreadPool::new(threads).unwrap();
            let selection = Selection::Measure {
                pool: &pool,
                batch: 1,
                agents: 3,
            };
            let net = IaTcnn::from_weights_with(&file, isa, selection).unwrap();
            for c in net.conv_choices() {
                let timed: Vec<_> = c.timings.iter().map(|t| t.algorithm).collect();
                assert_eq!(timed, Conv1dAlgorithm::ALL, "{case}");
                assert!(timed.contains(&c.chosen), "{case}");
                // Sequences a call: 3 agents in the agent frame, 1 window
                // in the scene frame.
                let sequences = if case.contains("agent") { 3 } else { 1 };
                assert_eq!((c.threads, c.batch), (threads, sequences), "{case}");
            }
            let chosen: Vec<_> = net.conv_choices().iter().map(|c| c.chosen.name()).collect();
            assert_eq!(net.conv_algorithms(), chosen, "{case}");
            let b = io["window"].shape[0];
            let mut ws = net.workspace(b);
            let window = first_of_batch(&io["window"], b);
            let mask = first_of_batch(&io["mask"], b);
            let pred = net.forward(&pool, &window, &mask, &mut ws).unwrap();
            let what = format!("{case} measured {chosen:?}, {threads} thread(s)");
            assert_close(&format!("{what} mean"), &pred.mean, &io["mean"].data, TOL);
            assert_close(
                &format!("{what} sigma"),
                &pred.sigma,
                &io["sigma"].data,
                TOL,
            );
            assert_close(&format!("{what} rho"), &pred.rho, &io["rho"].data, TOL);
        }
    }
}

#[test]
fn measured_attenet_matches_the_golden() {
    let isa = Isa::selected().unwrap();
    let io = read_io("attenet_small.io.safetensors");
    let file =
        streetcross::io::weights::WeightFile::open(&common::golden("attenet_small.safetensors"))
            .unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let selection = Selection::Measure {
        pool: &pool,
        batch: 1,
        agents: 1,
    };
    let net = Attenet::from_weights_with(&file, isa, selection).unwrap();
    let choices = net.conv3x3_choices();
    assert!(!choices.is_empty());
    for (unit, c) in &choices {
        assert!(!c.timings.is_empty(), "{unit}");
        assert!(c.timings.iter().any(|t| t.algorithm == c.chosen), "{unit}");
    }
    let b = io["image"].shape[0];
    let mut ws = net.workspace(b);
    let out = net.forward(&pool, &io["image"].data, &mut ws).unwrap();
    assert_close(
        "attenet_small measured logits",
        &out.logits,
        &io["logits"].data,
        TOL,
    );
}

#[test]
fn inspect_calibrate_reports_every_layer_and_candidate() {
    let file = "tests/golden/ia_tcnn_pose.safetensors";
    let o = streetcross(&["inspect", file, "--calibrate", "--threads", "1", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cal = &doc["calibration"];
    assert_eq!(cal["threads"], 1);
    let layers = cal["layers"].as_array().unwrap();
    let net = Network::load(file, Isa::Scalar).unwrap();
    let Network::IaTcnn(net) = net else {
        panic!("not IA-TCNN")
    };
    assert_eq!(layers.len(), net.conv_choices().len());
    for l in layers {
        let times = l["median_us"].as_object().unwrap();
        assert_eq!(times.len(), Conv1dAlgorithm::ALL.len(), "{l}");
        assert!(times.contains_key(l["chosen"].as_str().unwrap()), "{l}");
        assert!(times.contains_key(l["by_rule"].as_str().unwrap()), "{l}");
    }
    // Without the flag nothing is timed.
    let o = streetcross(&["inspect", file, "--json"]);
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(doc.get("calibration").is_none());
}
