//! The L-CAS and DUT protocols (`streetcross::eval::datasets`): window
//! counts per split, disjoint splits, finite CV figures, past-only pose
//! features, errors that name file and line, and the two commands.
//!
//! L-CAS and DUT are not shipped with the crate: tests that need them look
//! for `../shared/data` next to the repository and print a message and pass
//! when it is absent.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

mod common;

use common::streetcross;
use streetcross::Isa;
use streetcross::eval::datasets::{
    DUT_DIR, Dataset, LCAS_FILE, Split, dataset_windows, dut_clip_windows, dut_split,
    evaluate_dataset_windows, export_windows, lcas_windows,
};
use streetcross::eval::trajectory::{Model, TrajectoryWindow, angle_error};
use streetcross::io::tensor_file::read_tensors;
use streetcross::io::tracks::{parse_dut, parse_trajnet};
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::nets::random_weights;

/// `../shared/data` if it holds `dataset`, else `None` after saying so.
fn shared(dataset: Dataset) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let file = match dataset {
        Dataset::Lcas => LCAS_FILE,
        Dataset::Dut => DUT_DIR,
    };
    if dir.join(file).exists() {
        Some(dir)
    } else {
        println!(
            "skipping: {} not found under {} (L-CAS and DUT are not shipped)",
            file,
            dir.display()
        );
        None
    }
}

fn cv(dataset: Dataset) -> Model<'static> {
    let p = dataset.protocol();
    Model::Cv(ConstantVelocity::new(p.t_pred, p.dt as f32).unwrap())
}

/// (split, windows, scored agents), measured on the staged data.
const LCAS_COUNTS: [(Split, usize, usize); 3] = [
    (Split::Train, 622, 4_457),
    (Split::Val, 58, 466),
    (Split::Test, 126, 1_010),
];

/// (split, windows, scored agents), measured on the staged data.
const DUT_COUNTS: [(Split, usize, usize); 3] = [
    (Split::Train, 84, 1_269),
    (Split::Val, 9, 243),
    (Split::Test, 28, 536),
];

fn all_splits(dataset: Dataset, dir: &Path) -> Vec<(Split, Vec<TrajectoryWindow>)> {
    Split::ALL
        .into_iter()
        .map(|s| (s, dataset_windows(dataset, dir, s).unwrap()))
        .collect()
}

fn check_counts(dataset: Dataset, want: &[(Split, usize, usize); 3]) {
    let Some(dir) = shared(dataset) else { return };
    let p = dataset.protocol();
    let got: Vec<(Split, usize, usize)> = all_splits(dataset, &dir)
        .into_iter()
        .map(|(s, w)| {
            for win in &w {
                assert_eq!(win.split, s);
                assert_eq!(win.frame_times.len(), p.window_frames());
                assert!(win.scored_count() >= p.min_scored, "{}", win.key);
                assert!(win.agents.iter().all(|a| a.future.len() == p.t_pred));
                assert!(win.frame_times.windows(2).all(|t| t[1] > t[0]));
            }
            (
                s,
                w.len(),
                w.iter().map(TrajectoryWindow::scored_count).sum(),
            )
        })
        .collect();
    assert_eq!(got, want.to_vec(), "{dataset} (split, windows, scored)");
}

#[test]
fn lcas_window_counts_per_split_are_stable() {
    check_counts(Dataset::Lcas, &LCAS_COUNTS);
}

#[test]
fn dut_window_counts_per_split_are_stable() {
    check_counts(Dataset::Dut, &DUT_COUNTS);
}

#[test]
fn lcas_splits_are_disjoint_in_scenes_and_frames() {
    let Some(dir) = shared(Dataset::Lcas) else {
        return;
    };
    let splits = all_splits(Dataset::Lcas, &dir);
    let mut keys = HashSet::new();
    for (_, w) in &splits {
        for win in w {
            assert!(keys.insert(win.key.clone()), "{} in two splits", win.key);
        }
    }
    // Time order: every train frame before every val frame before every test frame.
    let range = |w: &[TrajectoryWindow]| {
        let lo = w
            .iter()
            .map(|w| w.frame_times[0])
            .fold(f64::INFINITY, f64::min);
        let hi = w
            .iter()
            .map(|w| *w.frame_times.last().unwrap())
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let (train, val, test) = (
        range(&splits[0].1),
        range(&splits[1].1),
        range(&splits[2].1),
    );
    assert!(train.1 < val.0, "train {train:?} val {val:?}");
    assert!(val.1 < test.0, "val {val:?} test {test:?}");
}

#[test]
fn dut_splits_are_disjoint_by_clip() {
    assert_eq!(dut_split(5), Split::Test);
    assert_eq!(dut_split(10), Split::Test);
    assert_eq!(dut_split(7), Split::Val);
    assert_eq!(dut_split(4), Split::Train);
    let Some(dir) = shared(Dataset::Dut) else {
        return;
    };
    let mut owner = std::collections::HashMap::new();
    for (s, w) in all_splits(Dataset::Dut, &dir) {
        for win in &w {
            let clip = win.key.split(' ').next().unwrap().to_owned();
            let n: u32 = clip.trim_start_matches("intersection_").parse().unwrap();
            assert_eq!(dut_split(n), s, "{}", win.key);
            assert_eq!(
                *owner.entry(clip).or_insert(s),
                s,
                "{} in two splits",
                win.key
            );
        }
    }
}

#[test]
fn cv_figures_are_finite() {
    for dataset in Dataset::ALL {
        let Some(dir) = shared(dataset) else { continue };
        for split in [Split::Val, Split::Test] {
            let w = dataset_windows(dataset, &dir, split).unwrap();
            let r =
                evaluate_dataset_windows(dataset, split, &w, cv(dataset), 1, |_, _| {}).unwrap();
            println!("{r:?}");
            assert_eq!(r.windows, w.len());
            assert_eq!(r.unscored_dropped, 0);
            assert!(r.ade.is_finite() && r.ade > 0.0 && r.fde.is_finite() && r.fde >= r.ade);
            match dataset {
                Dataset::Lcas => assert!(r.heading_deg.is_none() && r.speed_mps.is_none()),
                Dataset::Dut => {
                    let (h, v) = (r.heading_deg.unwrap(), r.speed_mps.unwrap());
                    assert!(h.is_finite() && (0.0..=180.0).contains(&h), "{h}");
                    assert!(v.is_finite() && v >= 0.0, "{v}");
                }
            }
        }
    }
}

#[test]
fn angle_error_wraps() {
    let d = |a: f64, b: f64| angle_error(a.to_radians(), b.to_radians()).to_degrees();
    assert!((d(179.0, -179.0) - 2.0).abs() < 1e-9);
    assert!((d(10.0, 370.0)).abs() < 1e-9);
    assert!((d(0.0, 180.0) - 180.0).abs() < 1e-9);
    assert!((d(-90.0, 90.0) - 180.0).abs() < 1e-9);
}

const PED_HEADER: &str = "id,frame,label,x_est,y_est,vx_est,vy_est\n";
const VEH_HEADER: &str = "id,frame,label,x_est,y_est,psi_est,vel_est\n";

/// A synthetic DUT clip: pedestrian 0 accelerates along x over frames
/// 1..=300 (x = 0.001 f^2) and, from `turn` on, jumps sideways; its stored
/// vx/vy are nonsense (99) and must be ignored. Car 0 drives at the given
/// heading and speed.
fn synthetic_clip(turn: u64) -> (String, String) {
    let mut ped = PED_HEADER.to_owned();
    let mut veh = VEH_HEADER.to_owned();
    for f in 1..=300u64 {
        let x = 0.001 * (f * f) as f64;
        let y = if f >= turn { 5.0 } else { 0.0 };
        ped.push_str(&format!("0,{f},ped,{x},{y},99,99\n"));
        veh.push_str(&format!("0,{f},veh,{},10,0.25,3.5\n", 0.1 * f as f64));
    }
    (ped, veh)
}

#[test]
fn pose_features_use_past_only_differences() {
    let fps = 23.976;
    let dt = 12.0 / fps;
    let (ped, veh) = synthetic_clip(u64::MAX);
    let table = parse_dut(&ped, "p.csv", &veh, "v.csv").unwrap();
    let w = dut_clip_windows(&table, "intersection_99", Split::Train).unwrap();
    // Frames 1..=300, samples every 12 from frame 1: 25 samples, 6 windows.
    assert_eq!(w.len(), 6);
    let first = &w[0];
    for timed in &first.observed {
        let (f, d) = ((timed.t * fps).round() as u64, timed.detection);
        let (v, yaw) = (d.v.unwrap(), d.yaw.unwrap());
        if d.track_id == 0 {
            let x = |f: u64| 0.001 * (f * f) as f64;
            let want = if f == 1 {
                0.0 // first row of the track: no past
            } else {
                let g = f.saturating_sub(12).max(1);
                (x(f) - x(g)) / ((f - g) as f64 / fps)
            };
            assert!(
                (f64::from(v) - want).abs() < 1e-3 * want.max(1.0),
                "frame {f}: {v} vs {want}"
            );
            assert_eq!(yaw, 0.0);
        } else {
            // The car: heading and speed as the data gives them.
            assert_eq!((v, yaw), (3.5, 0.25));
        }
    }
    // Backward, not central: at frame 13 the central difference would differ.
    let at13 = first
        .observed
        .iter()
        .find(|d| d.detection.track_id == 0 && (d.t * fps).round() as u64 == 13)
        .unwrap();
    let backward = (0.169 - 0.001) / dt;
    assert!((f64::from(at13.detection.v.unwrap()) - backward).abs() < 1e-4);

    // Changing the track after a window's last observed frame changes
    // nothing that window observes.
    let obs_end = |w: &TrajectoryWindow| (w.observed_times().last().unwrap() * fps).round() as u64;
    let turn = obs_end(&w[2]) + 1;
    let (ped2, veh2) = synthetic_clip(turn);
    let table2 = parse_dut(&ped2, "p.csv", &veh2, "v.csv").unwrap();
    let w2 = dut_clip_windows(&table2, "intersection_99", Split::Train).unwrap();
    assert_eq!(w2.len(), w.len());
    for (k, (a, b)) in w.iter().zip(&w2).take(3).enumerate() {
        assert_eq!(a.observed, b.observed, "window {k}");
        assert_ne!(a.agents, b.agents, "window {k}: the future did change");
    }
    assert_ne!(w[3].observed, w2[3].observed);
}

/// A fresh temporary folder for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("streetcross_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn malformed_input_errors_name_file_and_line() {
    let dir = temp_dir("malformed");
    let lcas = dir.join(LCAS_FILE);
    std::fs::create_dir_all(lcas.parent().unwrap()).unwrap();
    std::fs::write(
        &lcas,
        "{\"scene\": {\"id\": 0, \"p\": 1, \"s\": 0, \"e\": 20}}\n{\"track\": {\"f\": 0, \"p\": 1, \"x\": \"a\", \"y\": 0}}\n",
    )
    .unwrap();
    let e = dataset_windows(Dataset::Lcas, &dir, Split::Train)
        .unwrap_err()
        .to_string();
    assert!(e.contains("lcas.ndjson line 2"), "{e}");

    let dut = dir.join(DUT_DIR);
    std::fs::create_dir_all(&dut).unwrap();
    std::fs::write(
        dut.join("intersection_01_traj_ped_filtered.csv"),
        format!("{PED_HEADER}0,1,ped,1,2,0,0\n0,2,ped,nope,2,0,0\n"),
    )
    .unwrap();
    std::fs::write(
        dut.join("intersection_01_traj_veh_filtered.csv"),
        format!("{VEH_HEADER}0,1,veh,1,2,0,1\n"),
    )
    .unwrap();
    let e = dataset_windows(Dataset::Dut, &dir, Split::Train)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("intersection_01_traj_ped_filtered.csv line 3"),
        "{e}"
    );

    // A missing vehicle file, and a missing data set, are named too.
    std::fs::write(
        dut.join("intersection_02_traj_ped_filtered.csv"),
        PED_HEADER,
    )
    .unwrap();
    let e = dataset_windows(Dataset::Dut, &dir, Split::Val)
        .unwrap_err()
        .to_string();
    assert!(e.contains("intersection_02_traj_veh_filtered.csv"), "{e}");
    let e = dataset_windows(Dataset::Lcas, &dir.join("nowhere"), Split::Test)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("lcas.ndjson") && e.contains("not shipped"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cli_eval_json_and_errors() {
    let o = streetcross(&[
        "eval-trajectories",
        "--dataset",
        "lcas",
        "--model",
        "cv",
        "--data",
        "/no/such/folder",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("lcas.ndjson") && err.contains("not shipped"),
        "{err}"
    );
    let o = streetcross(&[
        "eval-trajectories",
        "--dataset",
        "lcas",
        "--model",
        "cv",
        "--scene",
        "eth",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let o = streetcross(&["eval-trajectories", "--dataset", "mars", "--model", "cv"]);
    assert_eq!(o.status.code(), Some(2));

    for dataset in Dataset::ALL {
        if shared(dataset).is_none() {
            continue;
        }
        let o = streetcross(&[
            "eval-trajectories",
            "--dataset",
            dataset.name(),
            "--model",
            "cv",
            "--json",
            "--threads",
            "1",
        ]);
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(v["dataset"], dataset.name());
        assert_eq!(v["split"], "test");
        assert_eq!(v["model"], "cv");
        let want = match dataset {
            Dataset::Lcas => LCAS_COUNTS[2],
            Dataset::Dut => DUT_COUNTS[2],
        };
        assert_eq!(v["windows"], want.1);
        assert_eq!(v["agents"], want.2);
        let mut keys = vec!["ade", "fde"];
        if dataset == Dataset::Dut {
            keys.extend(["heading_deg", "speed_mps"]);
        } else {
            assert!(v.get("heading_deg").is_none());
        }
        for key in keys {
            assert!(v[key].as_f64().is_some_and(f64::is_finite), "{key}: {v}");
        }
    }
}

#[test]
fn cli_export_windows_shapes_and_metadata() {
    for dataset in Dataset::ALL {
        let Some(dir) = shared(dataset) else { continue };
        let p = dataset.protocol();
        let out = temp_dir(&format!("export_{dataset}")).join("val.safetensors");
        let o = streetcross(&[
            "export-windows",
            "--dataset",
            dataset.name(),
            "--split",
            "val",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let t = read_tensors(&out).unwrap();
        let windows = dataset_windows(dataset, &dir, Split::Val).unwrap();
        let (w, n, f) = (windows.len(), p.n_max, p.features());
        assert_eq!(t["window"].shape, [w, n, p.t_obs, f]);
        assert_eq!(t["mask"].shape, [w, n, p.t_obs]);
        assert_eq!(t["future"].shape, [w, n, p.t_pred, f]);
        assert_eq!(t["future_mask"].shape, [w, n, p.t_pred]);
        assert_eq!(t["scored"].shape, [w, n]);
        let scored: usize = windows.iter().map(TrajectoryWindow::scored_count).sum();
        let in_file = t["scored"].data.iter().filter(|&&s| s == 1.0).count();
        assert_eq!(in_file, scored);
        // A scored slot is observed and has its whole future.
        for (i, &s) in t["scored"].data.iter().enumerate() {
            if s == 1.0 {
                let fm = &t["future_mask"].data[i * p.t_pred..(i + 1) * p.t_pred];
                assert!(fm.iter().all(|&m| m == 1.0));
            }
        }
        // The protocol is in the header's __metadata__.
        let bytes = std::fs::read(&out).unwrap();
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
        let meta = &header["__metadata__"];
        assert_eq!(meta["dataset"], dataset.name());
        assert_eq!(meta["split"], "val");
        assert_eq!(meta["t_obs"], p.t_obs.to_string());
        assert_eq!(meta["t_pred"], p.t_pred.to_string());
        assert_eq!(meta["profile"], p.profile.name());
        assert_eq!(meta["dropped_agents"], "0");
        assert!(meta["fps"].as_str().is_some() && meta["split_rule"].as_str().is_some());
        let _ = std::fs::remove_dir_all(out.parent().unwrap());
    }
}

/// A seeded random IA-TCNN (small, so the test is quick).
fn random_net(profile: &str, n_max: usize, t_obs: usize, t_pred: usize) -> IaTcnn {
    let cfg = format!(
        r#"{{"format_version": 1, "network": "ia_tcnn", "profile": "{profile}", "n_max": {n_max},
            "t_obs": {t_obs}, "t_pred": {t_pred}, "filters": 16, "kernel": 5,
            "origin": "centroid", "input_scale": 0.1}}"#
    );
    let cfg: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&cfg).unwrap();
    IaTcnn::from_weights(&random_weights(&cfg, 3).unwrap(), Isa::Scalar).unwrap()
}

#[test]
fn ia_tcnn_models_are_evaluated_and_checked_against_the_protocol() {
    for dataset in Dataset::ALL {
        let Some(dir) = shared(dataset) else { continue };
        let p = dataset.protocol();
        let w = dataset_windows(dataset, &dir, Split::Val).unwrap();
        let net = random_net(p.profile.name(), p.n_max, p.t_obs, p.t_pred);
        let r =
            evaluate_dataset_windows(dataset, Split::Val, &w, Model::IaTcnn(&net), 2, |_, _| {})
                .unwrap();
        assert_eq!(r.model, "ia_tcnn");
        assert_eq!(
            (r.agents, r.unscored_dropped),
            (w.iter().map(TrajectoryWindow::scored_count).sum(), 0)
        );
        assert!(r.ade.is_finite() && r.fde.is_finite());
        assert_eq!(r.heading_deg.is_some(), dataset == Dataset::Dut);

        // Too few slots: scored agents are counted as dropped, never silently lost.
        let slots = if dataset == Dataset::Dut { 24 } else { 4 };
        let small = random_net(p.profile.name(), slots, p.t_obs, p.t_pred);
        let r =
            evaluate_dataset_windows(dataset, Split::Val, &w, Model::IaTcnn(&small), 1, |_, _| {})
                .unwrap();
        assert!(r.unscored_dropped > 0 && r.agents > 0);
        let e = export_windows(&p, &w, slots).unwrap();
        assert!(e.dropped_agents >= e.dropped_scored && e.dropped_scored > 0);

        // A model of another shape or profile is refused.
        let other = if dataset == Dataset::Dut {
            "xy"
        } else {
            "pose"
        };
        let wrong = random_net(other, p.n_max, p.t_obs, p.t_pred);
        let e =
            evaluate_dataset_windows(dataset, Split::Val, &w, Model::IaTcnn(&wrong), 1, |_, _| {})
                .unwrap_err()
                .to_string();
        assert!(e.contains("profile"), "{e}");
        let wrong = random_net(p.profile.name(), p.n_max, p.t_obs + 1, p.t_pred);
        assert!(
            evaluate_dataset_windows(dataset, Split::Val, &w, Model::IaTcnn(&wrong), 1, |_, _| {})
                .is_err()
        );
    }
}

#[test]
fn inconsistent_tables_are_errors_not_panics() {
    // Two rows of one pedestrian in one frame.
    let ped = format!("{PED_HEADER}0,1,ped,1,2,0,0\n0,1,ped,1,3,0,0\n");
    let table = parse_dut(&ped, "p.csv", VEH_HEADER, "v.csv").unwrap();
    let e = dut_clip_windows(&table, "intersection_01", Split::Train)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("p.csv") && e.contains("two rows in frame 1"),
        "{e}"
    );

    // A clip spanning an absurd frame range.
    let ped = format!("{PED_HEADER}0,1,ped,1,2,0,0\n0,900000000000,ped,1,3,0,0\n");
    let table = parse_dut(&ped, "p.csv", VEH_HEADER, "v.csv").unwrap();
    assert!(dut_clip_windows(&table, "intersection_01", Split::Train).is_err());

    // An L-CAS scene shorter than a window, and one at the end of u64.
    let text = "{\"scene\": {\"id\": 3, \"p\": 1, \"s\": 0, \"e\": 10}}\n\
                {\"track\": {\"f\": 0, \"p\": 1, \"x\": 0, \"y\": 0}}\n";
    let (table, scenes) = parse_trajnet(text, "lcas.ndjson").unwrap();
    let e = lcas_windows(&table, &scenes, Split::Train)
        .unwrap_err()
        .to_string();
    assert!(e.contains("scene 3 spans frames 0..=10"), "{e}");
    let text = "{\"scene\": {\"id\": 3, \"p\": 1, \"s\": 0, \"e\": 18446744073709551615}}\n\
                {\"track\": {\"f\": 0, \"p\": 1, \"x\": 0, \"y\": 0}}\n";
    let (table, scenes) = parse_trajnet(text, "lcas.ndjson").unwrap();
    assert!(
        lcas_windows(&table, &scenes, Split::Train)
            .unwrap()
            .is_empty()
    );
}
