//! The ETH/UCY evaluation protocol (Social GAN): window and trajectory
//! counts on the shipped test files, windowing and scoring on hand-made
//! tables, the metrics on known numbers, the CV baseline's figures, and the
//! `eval-trajectories` command.

use std::path::{Path, PathBuf};

mod common;

use common::streetcross;
use streetcross::Isa;
use streetcross::eval::eth_ucy::{
    self, FRAME_DT, SCENES, T_OBS, T_PRED, WINDOW_FRAMES, evaluate, evaluate_windows,
    scene_windows, windows,
};
use streetcross::eval::prob::ForecastKind;
use streetcross::eval::trajectory::{
    self, EvalSpec, Evaluated, Model, Predictor, TrajectoryWindow, agent_errors, evaluate_with,
};
use streetcross::io::tracks::{SOCIAL_GAN_FPS, parse_social_gan};
use streetcross::kernels::ThreadPool;
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction};
use streetcross::scene::Profile;
use streetcross::scene::window::{Window, WindowBuilder};

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/eth_ucy")
}

fn cv() -> Model<'static> {
    Model::Cv(ConstantVelocity::new(T_PRED, FRAME_DT).unwrap())
}

/// (scene, test windows, scored pedestrian-trajectories), from the data
/// README, section 1.
const REFERENCE: [(&str, usize, usize); 5] = [
    ("eth", 70, 181),
    ("hotel", 301, 1_053),
    ("univ", 947, 24_334),
    ("zara1", 602, 2_253),
    ("zara2", 921, 5_833),
];

#[test]
fn shipped_test_sets_have_the_reference_window_and_trajectory_counts() {
    for (scene, want_windows, want_trajectories) in REFERENCE {
        let w = scene_windows(&data_dir(), scene).unwrap();
        let trajectories: usize = w.iter().map(TrajectoryWindow::scored_count).sum();
        assert_eq!(w.len(), want_windows, "{scene} windows");
        assert_eq!(trajectories, want_trajectories, "{scene} trajectories");
        for win in &w {
            assert_eq!(win.frame_times.len(), WINDOW_FRAMES);
            assert!(win.scored_count() >= 2);
            assert!(win.scored().all(|a| a.future_xy().unwrap().len() == T_PRED));
        }
    }
    let files = eth_ucy::test_files(&data_dir(), "univ").unwrap();
    let names: Vec<_> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_str().unwrap())
        .collect();
    assert_eq!(names, ["students001.txt", "students003.txt"]);
}

/// One row per (frame index, pedestrian); frame ids jump by 500 after
/// index 11 (a gap in the annotation), which the protocol ignores.
fn tiny_table_text(rows: &[(usize, u64, f32, f32)]) -> String {
    rows.iter()
        .map(|&(f, id, x, y)| {
            let frame = if f < 12 { f * 10 } else { f * 10 + 500 };
            format!("{frame}\t{id}.0\t{x}\t{y}\n")
        })
        .collect()
}

#[test]
fn hand_made_table_windows_and_scoring() {
    let mut rows = Vec::new();
    for f in 0..24 {
        let x = f as f32;
        rows.push((f, 1, x, 0.0)); // all 24 frames
        if f < 22 {
            rows.push((f, 2, 0.0, x)); // frames 0..=21
        }
        if (2..5).contains(&f) {
            rows.push((f, 3, -x, 1.0)); // observed only, never scored
        }
        if f < 20 {
            rows.push((f, 4, 5.0, 5.0)); // frames 0..=19: the first window
        }
        if f != 10 {
            rows.push((f, 5, 9.0, x)); // one frame missing: never scored
        }
    }
    let table = parse_social_gan(&tiny_table_text(&rows), "tiny.txt", SOCIAL_GAN_FPS).unwrap();
    let w = windows(&table);
    // 24 frames give 5 candidates; starts 3 and 4 score only pedestrian 1.
    let keys: Vec<&str> = w.iter().map(|w| w.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "tiny.txt frame index 0",
            "tiny.txt frame index 1",
            "tiny.txt frame index 2"
        ]
    );
    let scored = |w: &TrajectoryWindow| w.scored().map(|a| a.track_id).collect::<Vec<_>>();
    assert_eq!(scored(&w[0]), [1, 2, 4]);
    assert_eq!(scored(&w[1]), [1, 2]);
    assert_eq!(scored(&w[2]), [1, 2]);

    // Frame times are frame / 25 s, across the gap after index 11.
    let t: Vec<f64> = w[1].frame_times.clone();
    assert_eq!(t[0], 10.0 / 25.0);
    assert_eq!(t[10], 110.0 / 25.0);
    assert_eq!(t[11], 620.0 / 25.0);
    assert_eq!(w[1].observed_times(), &t[..T_OBS]);

    // Every agent of the observed frames feeds the input, scored or not.
    let mut fed: Vec<u64> = w[0].observed.iter().map(|d| d.detection.track_id).collect();
    fed.sort_unstable();
    fed.dedup();
    assert_eq!(fed, [1, 2, 3, 4, 5]);
    // 8 frames x (1, 2, 4, 5) plus pedestrian 3 in frames 2, 3, 4.
    assert_eq!(w[0].observed.len(), 8 * 4 + 3);
    assert!(
        w[0].observed
            .iter()
            .all(|d| d.t < w[0].frame_times[T_OBS] && d.t >= w[0].frame_times[0])
    );

    // The truth is the 12 frames after the observed ones.
    let scored_agents: Vec<_> = w[2].scored().collect();
    let want: Vec<[f32; 2]> = (10..22).map(|f| [f as f32, 0.0]).collect();
    assert_eq!(scored_agents[0].future_xy().unwrap(), want);
    assert_eq!(scored_agents[1].future_xy().unwrap()[11], [0.0, 21.0]);

    // Fewer than 20 distinct frames: no window.
    let short: Vec<_> = rows.iter().copied().filter(|r| r.0 < 19).collect();
    let table = parse_social_gan(&tiny_table_text(&short), "short.txt", SOCIAL_GAN_FPS).unwrap();
    assert!(windows(&table).is_empty());
}

#[test]
fn metrics_on_known_numbers() {
    // Constant offset (3, 4): every distance is 5.
    let pred = [[0.0f32, 0.0]; 12];
    let truth = [[3.0f32, 4.0]; 12];
    assert_eq!(agent_errors(&pred, &truth), (5.0, 5.0, 25.0));
    // Truth at (k, 0), k = 1..=12: ADE 6.5, FDE 12, mean k^2 = 650 / 12.
    let truth: Vec<[f32; 2]> = (1..=12).map(|k| [k as f32, 0.0]).collect();
    let (ade, fde, ade_sq) = agent_errors(&pred, &truth);
    assert_eq!((ade, fde), (6.5, 12.0));
    assert!((ade_sq - 650.0 / 12.0).abs() < 1e-12, "{ade_sq}");
}

#[test]
fn cv_on_a_synthetic_scene_has_known_errors() {
    // Pedestrian 1 walks at 1 m/s along x all along: CV is exact. Pedestrian
    // 2 walks at 1 m/s along y for the 8 observed frames and then stands
    // still: CV's error at step k is 0.4 k m.
    let mut rows = Vec::new();
    for f in 0..20 {
        rows.push((f, 1, 0.4 * f as f32, 0.0));
        let y = 0.4 * f.min(T_OBS - 1) as f32;
        rows.push((f, 2, 10.0, y));
    }
    let text: String = rows
        .iter()
        .map(|&(f, id, x, y)| format!("{}\t{id}\t{x}\t{y}\n", f * 10))
        .collect();
    let table = parse_social_gan(&text, "walk.txt", SOCIAL_GAN_FPS).unwrap();
    let w = windows(&table);
    assert_eq!(w.len(), 1);
    let r = evaluate_windows("walk", &w, cv(), 1, |_, _| {}).unwrap();
    assert_eq!((r.windows, r.agents, r.unscored_dropped), (1, 2, 0));
    // Means over the two agents: (0 + 0.4 * 6.5) / 2, (0 + 4.8) / 2,
    // (0 + 0.16 * 650 / 12) / 2.
    let close = |got: f64, want: f64| (got - want).abs() < 1e-5;
    assert!(close(r.ade, 1.3), "{}", r.ade);
    assert!(close(r.fde, 2.4), "{}", r.fde);
    assert!(close(r.ade_sq, 0.16 * 650.0 / 12.0 / 2.0), "{}", r.ade_sq);
    assert_eq!(r.evaluated, Evaluated::Scene("walk".into()));
    assert_eq!(r.model, "cv");
}

/// A model the crate does not know: every agent stays where it was last
/// seen. Anything that implements `Predictor` is scored like the shipped
/// models and baselines.
struct StandStill {
    out: Prediction,
}

impl Predictor for StandStill {
    fn name(&self) -> String {
        "stand-still".into()
    }

    fn forecast_kind(&self) -> ForecastKind {
        ForecastKind::Point
    }

    fn fitted(&self) -> (Option<usize>, Option<f64>) {
        (None, None)
    }

    fn check(&self, spec: &EvalSpec) -> streetcross::Result<()> {
        assert_eq!((spec.t_obs, spec.t_pred), (T_OBS, T_PRED));
        Ok(())
    }

    fn batch(&self) -> usize {
        1
    }

    fn builder(
        &self,
        _observed: &[streetcross::scene::TimedDetection],
        t_obs: usize,
    ) -> streetcross::Result<WindowBuilder> {
        WindowBuilder::new(8, t_obs, Profile::Xy)
    }

    fn predict(&mut self, windows: &[Window]) -> streetcross::Result<&Prediction> {
        let w = &windows[0];
        let mut out = ConstantVelocity::new(T_PRED, FRAME_DT)?.output(w.n_max, Profile::Xy);
        for slot in 0..w.n_max {
            if let Some(last) = (0..w.t_obs).rev().find(|&t| w.valid(slot, t)) {
                let f = w.feature(slot, last);
                for k in 0..T_PRED {
                    let o = (slot * T_PRED + k) * 2;
                    out.mean[o..o + 2].copy_from_slice(&f[..2]);
                }
            }
        }
        self.out = out;
        Ok(&self.out)
    }
}

#[test]
fn any_predictor_is_scored_by_the_one_evaluator() {
    // The scene of the CV test, the other way round: standing still is
    // exact for pedestrian 2 and 0.4 k m off for pedestrian 1.
    let mut rows = Vec::new();
    for f in 0..20 {
        rows.push((f, 1, 0.4 * f as f32, 0.0));
        rows.push((f, 2, 10.0, 0.4 * f.min(T_OBS - 1) as f32));
    }
    let text: String = rows
        .iter()
        .map(|&(f, id, x, y)| format!("{}\t{id}\t{x}\t{y}\n", f * 10))
        .collect();
    let table = parse_social_gan(&text, "walk.txt", SOCIAL_GAN_FPS).unwrap();
    let w = windows(&table);
    let mut model = StandStill {
        out: Prediction::default(),
    };
    let r = evaluate_with(&eth_ucy::spec("walk"), &w, &mut model, |_, _| {}).unwrap();
    assert_eq!(
        (r.model.as_str(), r.agents, r.unscored_dropped),
        ("stand-still", 2, 0)
    );
    let close = |got: f64, want: f64| (got - want).abs() < 1e-5;
    assert!(close(r.ade, 1.3) && close(r.fde, 2.4), "{r:?}");
    assert_eq!(r.prob.min_ade_20, None);
}

#[test]
fn cv_average_over_the_five_scenes_is_in_the_expected_range() {
    let mut results = Vec::new();
    println!("scene    windows   agents    ADE    FDE  ADE_sq");
    for scene in SCENES {
        let r = evaluate(scene, &data_dir(), cv(), 1, |_, _| {}).unwrap();
        println!(
            "{:<8} {:>7} {:>8} {:>6.3} {:>6.3} {:>7.3}",
            r.evaluated, r.windows, r.agents, r.ade, r.fde, r.ade_sq
        );
        assert!(r.ade.is_finite() && r.fde.is_finite() && r.ade_sq.is_finite());
        assert_eq!(r.unscored_dropped, 0, "CV gets a slot for every agent");
        results.push(r);
    }
    let avg = trajectory::average(&results).unwrap();
    println!(
        "{:<8} {:>7} {:>8} {:>6.3} {:>6.3} {:>7.3}",
        avg.evaluated, avg.windows, avg.agents, avg.ade, avg.fde, avg.ade_sq
    );
    assert_eq!((avg.windows, avg.agents), (2_841, 33_654));
    assert!((0.45..=0.65).contains(&avg.ade), "CV ADE {}", avg.ade);
    assert!((0.95..=1.35).contains(&avg.fde), "CV FDE {}", avg.fde);
}

#[test]
fn batched_ia_tcnn_matches_one_window_at_a_time() {
    // The example model is untrained: this checks the batching and the
    // scoring, not the quality.
    let net = IaTcnn::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/example/ia_tcnn_xy_eth.safetensors"),
        Isa::selected().unwrap(),
    )
    .unwrap();
    let w = scene_windows(&data_dir(), "eth").unwrap();
    let mut calls = Vec::new();
    let r = evaluate_windows("eth", &w, Model::IaTcnn(&net), 2, |d, t| calls.push((d, t))).unwrap();
    assert_eq!(calls, [(64, 70), (70, 70)]);
    assert_eq!((r.windows, r.model.as_str()), (70, "ia_tcnn"));

    let c = net.config();
    let builder = WindowBuilder::new(c.n_max, T_OBS, Profile::Xy).unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let mut ws = net.workspace(1);
    let (mut sum, mut n, mut dropped) = (0.0, 0, 0);
    for win in &w {
        let built = builder.build(&win.observed, win.observed_times()).unwrap();
        let p = net
            .forward(&pool, &built.data, &built.mask, &mut ws)
            .unwrap();
        for a in win.scored() {
            let Some(slot) = built.slots.iter().position(|&s| s == Some(a.track_id)) else {
                dropped += 1;
                continue;
            };
            let pred: Vec<[f32; 2]> = (0..T_PRED)
                .map(|k| {
                    let o = (slot * T_PRED + k) * 2;
                    [p.mean[o], p.mean[o + 1]]
                })
                .collect();
            sum += agent_errors(&pred, &a.future_xy().unwrap()).0;
            n += 1;
        }
    }
    assert_eq!((r.agents, r.unscored_dropped), (n, dropped));
    let ade = sum / n as f64;
    assert!(
        (r.ade - ade).abs() <= 1e-5 * ade.max(1.0),
        "{} vs {ade}",
        r.ade
    );
}

#[test]
fn too_many_agents_for_n_max_are_counted_not_scored() {
    // The example model has 64 slots; univ has windows with more agents in
    // the first observed frame.
    let net = IaTcnn::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/example/ia_tcnn_xy_eth.safetensors"),
        Isa::selected().unwrap(),
    )
    .unwrap();
    let r = evaluate("univ", &data_dir(), Model::IaTcnn(&net), 2, |_, _| {}).unwrap();
    assert!(r.unscored_dropped > 0);
    assert_eq!(r.agents + r.unscored_dropped, 24_334);
}

#[test]
fn cli_prints_the_json_fields() {
    let o = streetcross(&[
        "eval-trajectories",
        "--model",
        "cv",
        "--scene",
        "eth",
        "--json",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(v["scene"], "eth");
    assert_eq!(v["model"], "cv");
    assert_eq!(v["windows"], 70);
    assert_eq!(v["agents"], 181);
    for key in ["ade", "fde", "ade_sq"] {
        let x = v[key].as_f64().unwrap_or(f64::NAN);
        assert!(x.is_finite() && x > 0.0, "{key}: {}", v[key]);
    }
    // A point forecast has no probabilistic figures: typed nulls.
    for key in [
        "min_ade_20",
        "min_fde_20",
        "nll",
        "calib_1sigma",
        "calib_2sigma",
        "cv_k",
        "cv_sigma_a",
    ] {
        assert!(v[key].is_null(), "{key}: {v}");
    }
    assert_eq!(v["frame_step"], 10);
    let r = evaluate("eth", &data_dir(), cv(), 1, |_, _| {}).unwrap();
    assert!((v["ade"].as_f64().unwrap() - r.ade).abs() < 1e-12);
}

#[test]
fn cli_table_all_scenes_and_errors() {
    let o = streetcross(&["eval-trajectories", "--model", "cv", "--scene", "all"]);
    assert!(o.status.success());
    let stdout = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 7, "{stdout}");
    assert!(
        lines[0].split_whitespace().eq([
            "scene", "model", "windows", "agents", "ADE", "FDE", "ADE_sq", "minADE20", "minFDE20",
            "NLL", "cal1s%", "cal2s%", "fit"
        ]),
        "{stdout}"
    );
    // CV is a point forecast: no probabilistic figures, no fitted parameter.
    assert!(
        lines[1].split_whitespace().skip(7).all(|c| c == "-"),
        "{stdout}"
    );
    assert!(lines[6].starts_with("average"), "{stdout}");

    let o = streetcross(&[
        "eval-trajectories",
        "--weights",
        "weights/no_such_model.safetensors",
        "--scene",
        "eth",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no_such_model.safetensors"));

    let o = streetcross(&["eval-trajectories", "--model", "cv", "--scene", "mars"]);
    assert_eq!(o.status.code(), Some(2));
}
