//! IA-TCNN against the PyTorch reference: every variant and profile, batch 1
//! and batch 3, every kernel path this CPU has, one and two threads. The
//! comparison walks the network in order (input, blocks, head, outputs), so
//! a failure names the first layer that diverges. The agent-frame cases
//! (`*_agent*`) also compare each slot's ego frame and neighbours; their
//! block and head traces only on the slots with a valid frame (the others
//! run no sequence in the engine, and the reference leaves them unspecified).
//! Each case runs with the cost rule's algorithms and again with each Conv1D
//! algorithm on every layer, so no algorithm is covered only where the rule
//! happens to pick it.

mod common;

use common::{assert_close, first_of_batch, isas_to_test, read_io};
use streetcross::Isa;
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::algorithm::Conv1dAlgorithm;
use streetcross::kernels::calibrate::Selection;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction, Trace};

const TOL: f32 = 1e-4;

const CASES: [&str; 16] = [
    "ia_tcnn_xy",
    "ia_tcnn_pose",
    "ia_tcnn_xy_deep",
    "ia_tcnn_xy_full",
    "ia_linconv_xy",
    "ia_linconv_pose",
    "ia_drestcnn_xy",
    "ia_drestcnn_pose",
    "ia_tcnn_xy_cv",
    "ia_drestcnn_pose_cv",
    "ia_tcnn_xy_agent",
    "ia_tcnn_pose_agent",
    "ia_drestcnn_xy_agent",
    "ia_tcnn_xy_agent_full",
    "ia_tcnn_pose_floor",
    "ia_tcnn_xy_agent_floor",
];

const TRACE_ORDER: [&str; 8] = [
    "trace.input",
    "trace.ego",
    "trace.neighbours",
    "trace.origin",
    "trace.block0",
    "trace.block1",
    "trace.block2",
    "trace.head",
];

/// Traces recorded per agent-frame ego whose rows of slots with no valid
/// frame are not compared.
const EGO_ROW_TRACES: [&str; 4] = ["trace.block0", "trace.block1", "trace.block2", "trace.head"];

fn outputs(p: &Prediction) -> Vec<(&'static str, &[f32])> {
    let mut v = vec![
        ("mean", &p.mean[..]),
        ("sigma", &p.sigma[..]),
        ("rho", &p.rho[..]),
        ("p_valid", &p.p_valid[..]),
    ];
    if !p.quat.is_empty() {
        v.push(("quat", &p.quat[..]));
    }
    v
}

/// The rows of a `[B*N, ...]` trace of the first `b` windows whose slot has
/// a valid frame in `mask` (`[B, N, T_obs]`).
fn ego_rows(values: &[f32], rows: usize, mask: &[f32], b: usize, n_max: usize) -> Vec<f32> {
    let per_row = values.len() / rows;
    let t_obs = mask.len() / rows;
    (0..b * n_max)
        .filter(|&e| mask[e * t_obs..(e + 1) * t_obs].contains(&1.0))
        .flat_map(|e| values[e * per_row..(e + 1) * per_row].iter().copied())
        .collect()
}

fn check_case(case: &str) {
    let io = read_io(&format!("{case}.io.safetensors"));
    let batch = io["window"].shape[0];
    let file = WeightFile::open(&common::golden(&format!("{case}.safetensors")))
        .unwrap_or_else(|e| panic!("{case}: {e}"));
    let selections =
        std::iter::once(Selection::Rule).chain(Conv1dAlgorithm::ALL.map(Selection::Conv1dPinned));
    for (isa, selection) in isas_to_test()
        .into_iter()
        .flat_map(|isa| selections.clone().map(move |s| (isa, s)))
    {
        let net = IaTcnn::from_weights_with(&file, isa, selection)
            .unwrap_or_else(|e| panic!("{case}: {e}"));
        let n_max = net.config().n_max;
        let algorithms = net.conv_algorithms().join(", ");
        for threads in [1, 2] {
            let pool = ThreadPool::new(threads).unwrap();
            for b in [1, batch] {
                let what = format!("{case} [{isa}, {algorithms}, {threads} thread(s), B={b}]");
                let window = first_of_batch(&io["window"], b);
                let mask = first_of_batch(&io["mask"], b);
                let mut ws = net.workspace(b);
                let mut trace = Trace::default();
                let pred = net
                    .forward_traced(&pool, &window, &mask, &mut ws, &mut trace)
                    .unwrap_or_else(|e| panic!("{what}: {e}"))
                    .clone();
                for name in TRACE_ORDER {
                    // Scene-frame goldens have no ego traces; the full-size
                    // agent golden has no block traces.
                    let Some(want) = io.get(name) else {
                        continue;
                    };
                    let (shape, got) = trace
                        .get(name)
                        .unwrap_or_else(|| panic!("{what}: no {name}"));
                    assert_eq!(&shape[1..], &want.shape[1..], "{what}: {name} shape");
                    let agent_rows = want.shape[0] == batch * n_max && name != "trace.origin";
                    let want = if agent_rows {
                        // Agent traces are per slot: the first b windows' slots.
                        want.data[..want.data.len() / batch * b].to_vec()
                    } else {
                        first_of_batch(want, b)
                    };
                    let (got, want) = if agent_rows && EGO_ROW_TRACES.contains(&name) {
                        let rows = b * n_max;
                        (
                            ego_rows(got, rows, &mask, b, n_max),
                            ego_rows(&want, rows, &mask, b, n_max),
                        )
                    } else {
                        (got.to_vec(), want)
                    };
                    assert_close(&format!("{what} {name}"), &got, &want, TOL);
                }
                for (name, got) in outputs(&pred) {
                    assert_close(
                        &format!("{what} {name}"),
                        got,
                        &first_of_batch(&io[name], b),
                        TOL,
                    );
                }
                // The untraced path skips work (the last conv's observed
                // steps); it must give the same outputs.
                let fast = net.forward(&pool, &window, &mask, &mut ws).unwrap().clone();
                for ((name, got), (_, want)) in outputs(&fast).into_iter().zip(outputs(&pred)) {
                    assert_close(&format!("{what} untraced {name}"), got, want, TOL);
                }
            }
        }
    }
}

#[test]
fn ia_tcnn_xy() {
    check_case(CASES[0]);
}

#[test]
fn ia_tcnn_pose() {
    check_case(CASES[1]);
}

#[test]
fn ia_tcnn_xy_deep() {
    check_case(CASES[2]);
}

#[test]
fn ia_tcnn_xy_full_size_f16_weights() {
    check_case(CASES[3]);
}

#[test]
fn ia_linconv_xy() {
    check_case(CASES[4]);
}

#[test]
fn ia_linconv_pose_bf16_weights() {
    check_case(CASES[5]);
}

#[test]
fn ia_drestcnn_xy() {
    check_case(CASES[6]);
}

#[test]
fn ia_drestcnn_pose() {
    check_case(CASES[7]);
}

#[test]
fn ia_tcnn_xy_constant_velocity_residual_base() {
    check_case(CASES[8]);
}

#[test]
fn ia_drestcnn_pose_constant_velocity_residual_base() {
    check_case(CASES[9]);
}

#[test]
fn ia_tcnn_xy_agent_frame() {
    check_case(CASES[10]);
}

#[test]
fn ia_tcnn_pose_agent_frame() {
    check_case(CASES[11]);
}

#[test]
fn ia_drestcnn_xy_agent_frame_without_mask_channel() {
    check_case(CASES[12]);
}

#[test]
fn ia_tcnn_xy_agent_frame_robot_case_f16_weights() {
    check_case(CASES[13]);
}

#[test]
fn ia_tcnn_pose_sigma_floor() {
    check_case(CASES[14]);
}

#[test]
fn ia_tcnn_xy_agent_frame_sigma_floor() {
    check_case(CASES[15]);
}

/// The uncertainty floor, against the same network without it: step k's
/// covariance in the caller's frame gains `(floor * (k + 1))^2 I` and
/// nothing else moves, not even ARCP's G; in the agent golden, G's sigmas
/// and rho are the reference's values before the floor.
#[test]
fn sigma_floor_adds_to_the_covariance_only() {
    for case in ["ia_tcnn_pose_floor", "ia_tcnn_xy_agent_floor"] {
        let io = read_io(&format!("{case}.io.safetensors"));
        let batch = io["window"].shape[0];
        let (window, mask) = (&io["window"].data, &io["mask"].data);
        let pool = ThreadPool::new(2).unwrap();
        let mut net = IaTcnn::load(common::golden(&format!("{case}.safetensors")), Isa::Scalar)
            .unwrap_or_else(|e| panic!("{case}: {e}"));
        let floor = net.config().sigma_floor;
        assert!(floor > 0.0, "{case}");
        let mut ws = net.workspace(batch);
        let with_floor = net.forward(&pool, window, mask, &mut ws).unwrap().clone();
        let g_with_floor = ws.fusion_input().to_vec();
        net.set_sigma_floor(0.0).unwrap();
        let plain = net.forward(&pool, window, mask, &mut ws).unwrap().clone();
        assert_eq!(ws.fusion_input(), &g_with_floor[..], "{case}: G");
        assert_eq!(with_floor.mean, plain.mean, "{case}");
        assert_eq!(with_floor.p_valid, plain.p_valid, "{case}");
        assert_eq!(with_floor.quat, plain.quat, "{case}");
        let (t_pred, dims) = (plain.t_pred, plain.mean_dims);
        let agent = case.contains("agent");
        let n_max = net.config().n_max;
        let t_obs = net.config().t_obs;
        for (i, (&rho, &rho_f)) in plain.rho.iter().zip(&with_floor.rho).enumerate() {
            let slot = i / t_pred;
            let predicted = !agent || mask[slot * t_obs..(slot + 1) * t_obs].contains(&1.0);
            let f = if predicted {
                f64::from(floor) * (i % t_pred + 1) as f64
            } else {
                0.0 // an empty slot keeps sigma 1, rho 0
            };
            let s = |p: &Prediction, d: usize| f64::from(p.sigma[i * dims + d]);
            let cov = |sx: f64, sy: f64, r: f64| [sx * sx, sy * sy, r * sx * sy];
            let want = cov(s(&plain, 0), s(&plain, 1), f64::from(rho));
            let want = [want[0] + f * f, want[1] + f * f, want[2]];
            let got = cov(s(&with_floor, 0), s(&with_floor, 1), f64::from(rho_f));
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                    "{case} [{i}]: {got:?} vs {want:?}"
                );
            }
            if dims == 3 {
                assert_eq!(s(&with_floor, 2), s(&plain, 2), "{case}: speed sigma");
            }
        }
        if let (Some(sigma), Some(rho)) = (
            io.get("trace.unfloored_sigma"),
            io.get("trace.unfloored_rho"),
        ) {
            // xy: G holds (mu_x, mu_y, sigma_x, sigma_y, rho) * p_valid, sigmas times input_scale.
            let scale = net.config().input_scale;
            let mut want = Vec::new();
            let mut got = Vec::new();
            for (i, &p) in plain.p_valid.iter().enumerate() {
                want.extend([
                    sigma.data[i * 2] * scale * p,
                    sigma.data[i * 2 + 1] * scale * p,
                    rho.data[i] * p,
                ]);
                got.extend_from_slice(&g_with_floor[i * 5 + 2..i * 5 + 5]);
            }
            assert_close(&format!("{case} G before the floor"), &got, &want, TOL);
        }
        assert_eq!(batch * n_max * t_pred, plain.rho.len());
    }
}

#[test]
fn every_golden_file_is_covered() {
    let dir = common::golden("");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if let Some(case) = name
            .strip_suffix(".io.safetensors")
            .filter(|c| c.starts_with("ia_"))
        {
            assert!(CASES.contains(&case), "golden case {case} has no test");
        }
    }
}

/// A pinned selection runs its algorithm on every conv layer, so
/// `check_case` compares each algorithm with the reference on every golden
/// (the cost rule alone picks the direct conv on all of them: small layers,
/// whose transforms cost Toom-Cook more than it saves).
#[test]
fn pinned_runs_cover_every_algorithm_on_every_layer() {
    for case in CASES {
        let file = WeightFile::open(&common::golden(&format!("{case}.safetensors"))).unwrap();
        for algo in Conv1dAlgorithm::ALL {
            let net = IaTcnn::from_weights_with(&file, Isa::Scalar, Selection::Conv1dPinned(algo))
                .unwrap_or_else(|e| panic!("{case}: {e}"));
            let ran = net.conv_algorithms();
            assert!(!ran.is_empty(), "{case}: no conv layer");
            assert!(
                ran.iter().all(|name| *name == algo.name()),
                "{case} pinned to {algo} runs {ran:?}"
            );
        }
    }
}
