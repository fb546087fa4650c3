//! The shipped leave-one-out ETH/UCY models (`weights/eth_ucy/<scene>/`,
//! agent frame) and the scene-frame models they replaced
//! (`weights/scene_frame/eth_ucy/<scene>/`) reproduce the README's results
//! table on the shipped test scenes, on every kernel path this CPU has: a
//! change to the engine, the weights, the config (their `sigma_floor`) or
//! the protocol that moves a figure shows up here.

use std::path::{Path, PathBuf};

use streetcross::eval::datasets::{self, DUT_DIR, Dataset, LCAS_FILE, Split};
use streetcross::eval::eth_ucy::{self, SCENES};
use streetcross::eval::trajectory::Model;
use streetcross::kernels::isa::Isa;
use streetcross::nets::config::{Frame, ResidualBase};
use streetcross::nets::ia_tcnn::IaTcnn;

mod common;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// (scene, ADE, FDE) of the shipped agent-frame IA-TCNN models, as in the
/// README table.
const README_IA_TCNN: [(&str, f64, f64); 5] = [
    ("eth", 0.911, 1.930),
    ("hotel", 0.329, 0.634),
    ("univ", 0.516, 1.139),
    ("zara1", 0.430, 0.966),
    ("zara2", 0.321, 0.722),
];

/// The same for the scene-frame models of `weights/scene_frame/eth_ucy`.
const README_SCENE_FRAME: [(&str, f64, f64); 5] = [
    ("eth", 0.999, 2.238),
    ("hotel", 0.329, 0.624),
    ("univ", 0.540, 1.180),
    ("zara1", 0.434, 0.961),
    ("zara2", 0.336, 0.739),
];

/// The table rounds to 3 decimals; paths differ in the last float bits.
const TOL: f64 = 6e-4;

/// The uncertainty floor of the shipped ETH/UCY models (metres per step).
const SHIPPED_SIGMA_FLOOR: f32 = 0.02;

/// (scene, minADE20, minFDE20, NLL) of the shipped models, as in the
/// README's probabilistic table (with their `sigma_floor`).
const README_IA_TCNN_PROB: [(&str, f64, f64, f64); 5] = [
    ("eth", 0.549, 0.951, 4.552),
    ("hotel", 0.188, 0.331, 0.246),
    ("univ", 0.269, 0.512, 0.757),
    ("zara1", 0.227, 0.422, 0.298),
    ("zara2", 0.193, 0.375, -0.169),
];

#[test]
fn shipped_models_reproduce_the_readme_probabilistic_table() {
    let data = repo("data/eth_ucy");
    for isa in common::isas_to_test() {
        for &(scene, min_ade, min_fde, nll) in &README_IA_TCNN_PROB {
            let file = repo(&format!("weights/eth_ucy/{scene}/ia_tcnn.safetensors"));
            let net = IaTcnn::load(&file, isa).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(net.config().sigma_floor, SHIPPED_SIGMA_FLOOR, "{scene}");
            let r = eth_ucy::evaluate(scene, &data, Model::IaTcnn(&net), 2, |_, _| {}).unwrap();
            let (got_ade, got_fde, got_nll) = (
                r.prob.min_ade_20.unwrap(),
                r.prob.min_fde_20.unwrap(),
                r.prob.nll.unwrap(),
            );
            assert!(
                (got_ade - min_ade).abs() <= TOL
                    && (got_fde - min_fde).abs() <= TOL
                    && (got_nll - nll).abs() <= TOL,
                "{scene} [{isa}]: minADE20 {got_ade:.4} minFDE20 {got_fde:.4} NLL {got_nll:.4}, \
                 README says {min_ade} / {min_fde}, {nll}"
            );
        }
    }
}

#[test]
fn shipped_models_reproduce_the_readme_table() {
    check_table("weights/eth_ucy", Frame::Agent, &README_IA_TCNN);
}

#[test]
fn scene_frame_models_reproduce_the_readme_table() {
    check_table(
        "weights/scene_frame/eth_ucy",
        Frame::Scene,
        &README_SCENE_FRAME,
    );
}

fn check_table(dir: &str, frame: Frame, table: &[(&str, f64, f64)]) {
    let data = repo("data/eth_ucy");
    for isa in common::isas_to_test() {
        for &(scene, ade, fde) in table {
            let file = repo(&format!("{dir}/{scene}/ia_tcnn.safetensors"));
            let net = IaTcnn::load(&file, isa).unwrap_or_else(|e| panic!("{e}"));
            let c = net.config();
            assert_eq!(c.frame, frame, "{scene}");
            assert_eq!(c.residual_base, ResidualBase::ConstantVelocity, "{scene}");
            assert!(
                c.trained_on.contains(&format!("held-out scene {scene}")),
                "{scene}: {}",
                c.trained_on
            );
            let r = eth_ucy::evaluate(scene, &data, Model::IaTcnn(&net), 2, |_, _| {}).unwrap();
            assert_eq!(r.unscored_dropped, 0, "{scene}: N_max holds every agent");
            assert!(
                (r.ade - ade).abs() <= TOL && (r.fde - fde).abs() <= TOL,
                "{scene} [{isa}]: ADE {:.4} FDE {:.4}, README says {ade} / {fde}",
                r.ade,
                r.fde
            );
        }
    }
}

#[test]
fn every_scene_has_a_shipped_model() {
    for scene in SCENES {
        let file = repo(&format!("weights/eth_ucy/{scene}/ia_tcnn.safetensors"));
        let net = IaTcnn::load(&file, Isa::Scalar).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((net.config().t_obs, net.config().t_pred), (8, 12));
        // Size limit of the repository: no file over 20 MiB.
        assert!(std::fs::metadata(&file).unwrap().len() < 20 << 20);
    }
}

/// (data set, sigma_floor, ADE, FDE, minADE20, minFDE20, NLL) of the
/// shipped L-CAS and DUT models on their test splits, as in the README.
const README_LCAS_DUT: [(Dataset, f32, f64, f64, f64, f64, f64); 2] = [
    (Dataset::Lcas, 0.029, 0.950, 1.821, 0.516, 0.862, 3.614),
    (Dataset::Dut, 0.032, 0.719, 1.495, 0.387, 0.697, 1.928),
];

#[test]
fn shipped_lcas_and_dut_models_reproduce_the_readme_table() {
    let data = repo("../shared/data");
    for (dataset, floor, ade, fde, min_ade, min_fde, nll) in README_LCAS_DUT {
        let file = repo(&format!("weights/{dataset}/ia_tcnn.safetensors"));
        let net = IaTcnn::load(&file, Isa::Scalar).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(net.config().sigma_floor, floor, "{dataset}");
        let needed = match dataset {
            Dataset::Lcas => LCAS_FILE,
            Dataset::Dut => DUT_DIR,
        };
        if !data.join(needed).exists() {
            println!(
                "skipping {dataset}: {needed} not found under {}",
                data.display()
            );
            continue;
        }
        let r = datasets::evaluate_dataset(
            dataset,
            Split::Test,
            &data,
            Model::IaTcnn(&net),
            2,
            |_, _| {},
        )
        .unwrap();
        let got = [
            r.ade,
            r.fde,
            r.prob.min_ade_20.unwrap(),
            r.prob.min_fde_20.unwrap(),
            r.prob.nll.unwrap(),
        ];
        for (g, w) in got.iter().zip([ade, fde, min_ade, min_fde, nll]) {
            assert!((g - w).abs() <= TOL, "{dataset}: {got:?}, README says {w}");
        }
    }
}
