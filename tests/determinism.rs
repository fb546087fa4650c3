//! Determinism: the same inputs give bit-identical outputs at 1, 2 and 3
//! threads and from call to call, for every network of `tests/golden/` on
//! every kernel path this CPU has, and so does a whole crossing decision;
//! the file `streetcross run --output` writes is byte-identical from run to
//! run (its `__metadata__` keys once came out in `HashMap` order).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use streetcross::Isa;
use streetcross::crossing::{CrossingPredictor, Decision, Safety};
use streetcross::io::image::Rgb;
use streetcross::io::tensor::Tensor;
use streetcross::io::tensor_file::read_tensors;
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::arcp::ArcpInputs;
use streetcross::scene::{AgentClass, Detection};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Every golden network with its inputs: `NAME.safetensors` beside
/// `NAME.io.safetensors`.
fn networks() -> Vec<(String, PathBuf, PathBuf)> {
    let mut found: Vec<_> = std::fs::read_dir(golden_dir())
        .unwrap()
        .filter_map(|e| {
            let path = e.unwrap().path();
            let name = path.file_name()?.to_str()?.strip_suffix(".safetensors")?;
            if name.ends_with(".io") {
                return None;
            }
            let io = path.with_file_name(format!("{name}.io.safetensors"));
            io.exists().then(|| (name.to_string(), path.clone(), io))
        })
        .collect();
    found.sort();
    found
}

fn bits(values: &[f32]) -> impl Iterator<Item = u32> + '_ {
    values.iter().map(|v| v.to_bits())
}

/// Every output value of one forward pass, as bits.
fn forward_bits(net: &Network, pool: &ThreadPool, io: &BTreeMap<String, Tensor>) -> Vec<u32> {
    let data = |k: &str| io.get(k).map(|t| t.data.as_slice());
    let batch = ["window", "image", "mask", "features"]
        .iter()
        .find_map(|k| io.get(*k))
        .map(|t| t.shape[0])
        .expect("a batched input");
    let mut out = Vec::new();
    match net {
        Network::IaTcnn(n) => {
            let mut ws = n.workspace(batch);
            let p = n
                .forward(
                    pool,
                    data("window").unwrap(),
                    data("mask").unwrap(),
                    &mut ws,
                )
                .unwrap();
            for v in [&p.mean, &p.sigma, &p.rho] {
                out.extend(bits(v));
            }
        }
        Network::Attenet(n) => {
            let mut ws = n.workspace(batch);
            let l = n.forward(pool, data("image").unwrap(), &mut ws).unwrap();
            for v in [&l.logits, &l.probs, &l.features] {
                out.extend(bits(v));
            }
        }
        Network::Arcp(n) => {
            let mut ws = n.workspace(batch);
            let inputs = ArcpInputs {
                window: n.tcnn().and(data("window")),
                mask: n.tcnn().and(data("mask")),
                image: n.attenet().and(data("image")),
            };
            let o = n.forward(pool, inputs, &mut ws).unwrap();
            for v in [o.p_cross, o.logits, o.probs] {
                out.extend(bits(v));
            }
            if let Some(p) = o.trajectories {
                for v in [&p.mean, &p.sigma, &p.rho] {
                    out.extend(bits(v));
                }
            }
            if let Some(l) = o.light {
                out.extend(bits(&l.features));
            }
        }
        // The golden NCP's image is of one tick, its window of two: the
        // motion-only pass covers every kernel of the batch.
        Network::Ncp(n) => {
            let mut ws = n.workspace(batch);
            let o = n
                .forward(
                    pool,
                    data("window").unwrap(),
                    data("mask").unwrap(),
                    None,
                    &mut ws,
                )
                .unwrap();
            for v in [o.p_cross, o.logits, o.probs] {
                out.extend(bits(v));
            }
            for v in [
                &o.trajectories.mean,
                &o.trajectories.sigma,
                &o.trajectories.rho,
            ] {
                out.extend(bits(v));
            }
        }
        Network::Forest(f) => {
            let mut p = vec![0.0; batch];
            f.predict_batch(data("features").unwrap(), &mut p).unwrap();
            out.extend(bits(&p));
        }
    }
    out
}

#[test]
fn every_network_is_bit_identical_at_1_2_and_3_threads_on_every_path() {
    let pools: Vec<ThreadPool> = (1..=3).map(|t| ThreadPool::new(t).unwrap()).collect();
    let nets = networks();
    assert!(
        nets.len() >= 20,
        "found only {} golden networks",
        nets.len()
    );
    let isas = Isa::available();
    for isa in Isa::ALL {
        if !isa.is_available() {
            eprintln!("skipping kernel path {isa}: this CPU lacks it");
        }
    }
    for (name, weights, io) in &nets {
        let io = read_tensors(io).unwrap();
        for &isa in &isas {
            let net = Network::load(weights, isa).unwrap();
            let reference = forward_bits(&net, &pools[0], &io);
            assert!(!reference.is_empty(), "{name}: no outputs");
            for pool in &pools {
                for call in 0..2 {
                    let got = forward_bits(&net, pool, &io);
                    assert!(
                        got == reference,
                        "{name} on {isa}: {} threads, call {call}, differs from 1 thread",
                        pool.threads()
                    );
                }
            }
        }
    }
}

#[test]
fn a_crossing_decision_is_bit_identical_at_1_2_and_3_threads() {
    let image = Rgb {
        width: 96,
        height: 72,
        data: (0..96 * 72 * 3).map(|i| (i * 53 % 256) as f32).collect(),
    };
    let decide = |threads: usize| {
        let mut robot = CrossingPredictor::load(golden_dir().join("arcp_avg.safetensors"), threads)
            .unwrap()
            .with_safety(Safety {
                allow_untrained: true,
                ..Safety::default()
            });
        let mut tracks = robot.tracker(16).unwrap();
        let mut d = Decision::default();
        let mut all = Vec::new();
        for tick in 0..12 {
            let t = tick as f64 * 0.4;
            let seen: Vec<Detection> = (0..3u64)
                .map(|id| Detection {
                    track_id: id,
                    class: AgentClass::Pedestrian,
                    x: 3.0 * id as f32 - 0.4 * t as f32,
                    y: 1.5 - 0.2 * (id as f32) * t as f32,
                    v: None,
                    yaw: None,
                })
                .collect();
            let _ = tracks.push_frame(t, &seen).unwrap();
            robot.decide_into(Some(&image), None, tracks.window().unwrap(), t, &mut d);
            let p = d.p_cross().expect("the model ran");
            all.push(p.to_bits());
            let trajectories = d.trajectories.as_ref().expect("trajectories");
            all.extend(bits(&trajectories.mean));
            all.extend(bits(&d.light.as_ref().expect("light").probs));
        }
        all
    };
    let one = decide(1);
    for threads in [1, 2, 3] {
        assert!(decide(threads) == one, "{threads} threads differ from 1");
    }
}

fn run_output(dir: &Path, k: usize) -> Vec<u8> {
    let out = dir.join(format!("pred{k}.safetensors"));
    let status = Command::new(env!("CARGO_BIN_EXE_streetcross"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--weights",
            "weights/example/ia_tcnn_xy_eth.safetensors",
            "--input",
            "weights/example/eth_scenes.io.safetensors",
            "--threads",
            &(1 + k % 2).to_string(),
            "--output",
        ])
        .arg(&out)
        .output()
        .expect("the binary runs");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    std::fs::read(&out).unwrap()
}

#[test]
fn run_output_is_byte_identical_from_run_to_run() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("determinism_run");
    std::fs::create_dir_all(&dir).unwrap();
    // Each run is a new process with new `HashMap` keys: five runs made
    // the metadata order differ almost surely before the fix.
    let first = run_output(&dir, 0);
    for k in 1..5 {
        assert!(
            run_output(&dir, k) == first,
            "run {k} wrote other bytes than run 0"
        );
    }
}
