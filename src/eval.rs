//! The ETH/UCY evaluation protocol of Social GAN
//! (`docs/contract.md#evaluation-protocol`): windows, scoring and ADE / FDE
//! in metres.
//!
//! # Windows
//! Per file (one [`TrackTable`]), take the sorted distinct frame times;
//! every run of [`WINDOW_FRAMES`] (20) consecutive distinct frames, stride 1,
//! is a candidate window: [`T_OBS`] (8) observed frames, then [`T_PRED`]
//! (12) predicted ones. Frame ids are not required to be evenly spaced (the
//! files have gaps where nobody was annotated); the k-th predicted step is
//! compared with the k-th future distinct frame, as Social GAN does.
//! - An agent is *scored* if it has a row in all 20 frames.
//! - Every agent with a row in any of the 8 observed frames feeds the input.
//! - A window is kept only if at least [`MIN_SCORED`] (2) agents are scored.
//!
//! On the shipped test files this gives the data README's reference counts:
//! eth 70, hotel 301, univ 947, zara1 602, zara2 921 windows.
//!
//! # Metrics
//! Per scored agent, with `d_k` the Euclidean distance between the
//! predicted mean and the truth at step k (1..=12): ADE = mean of `d_k`,
//! FDE = `d_12`, and the paper's squared-error variant `ade_sq` = mean of
//! `d_k^2` (m², the paper calls it a mean squared error; reported as an extra,
//! clearly labelled figure). A scene's figures are the means over all its
//! scored agents, pooled over windows and files.
//!
//! A scored agent that did not fit into the model's `N_max` slots cannot be
//! scored: it is counted in [`SceneResult::unscored_dropped`] and left out
//! of the means, never silently.
//!
//! Models that predict a distribution are also scored by `minADE_20`,
//! `minFDE_20`, NLL and calibration on the same agents ([`prob`]); a
//! scene's figures are again means over its scored agents (NLL and
//! calibration over agents and steps).
//!
//! # Time step
//! Every model works in *annotated-frame steps*. A file's frame step is the
//! most common difference between its consecutive distinct frame ids
//! ([`most_common_step`]; 10 in every shipped file), or the one the caller
//! gives ([`load_scene`], `--frame-step`). Times are then
//! `frame / step * FRAME_DT` seconds, [`FRAME_DT`] = 0.4 s being the
//! protocol's 2.5 annotated frames per second: with step 10 that is the
//! usual `frame / 25`. So a file whose ids step by 5 and the same file with
//! ids doubled give exactly the same windows, times and figures, for CV as
//! for IA-TCNN (which only sees the frame order).
//!
//! # Baselines
//! [`Model`] holds the baselines of record ([`crate::nets::baselines`]):
//! `cv`, `cv-k` (k chosen on the training split by ADE, [`fit_cv`]),
//! `cv-gauss` (sigma `a * step`, `a` fitted on the training split by
//! maximum likelihood, [`fit_cv`]) and `cv-s` (Schoeller et al. 2020). A
//! baseline gets as many slots as the window has agents, so it never drops
//! one. For a scene S the training split is `<dir>/S/train/` of the
//! Social-GAN layout (never the test files).
//!
//! The L-CAS and DUT protocols (own splits, the `pose` profile, heading and
//! speed errors, exported training windows) and any TrajNet++ file are in
//! [`datasets`]; the traffic-light evaluation (AtteNet and the colour rule
//! on the Udacity / MIT photos) is in [`lights`].

pub mod crossing;
pub mod datasets;
pub mod lights;
pub mod prob;
pub mod scenarios;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::tracks::{TrackTable, most_common_step, read_social_gan};
use crate::kernels::ThreadPool;
use crate::nets::baselines::{ConstantVelocity, CvGauss, CvS, hold_observed_speed_heading};
use crate::nets::ia_tcnn::{IaTcnn, Prediction};
use crate::scene::Profile;
use crate::scene::TimedDetection;
use crate::scene::window::{Window, WindowBuilder};
use prob::{Forecast, ForecastKind, ProbMetrics, ProbSums, agent_stream};

/// The five leave-one-scene-out test scenes, in the usual table order.
pub const SCENES: [&str; 5] = ["eth", "hotel", "univ", "zara1", "zara2"];

/// Observed frames per window.
pub const T_OBS: usize = 8;

/// Predicted (scored) frames per window.
pub const T_PRED: usize = 12;

/// Frames per window, observed and predicted.
pub const WINDOW_FRAMES: usize = T_OBS + T_PRED;

/// A window is kept only with at least this many scored agents.
pub const MIN_SCORED: usize = 2;

/// Seconds between annotated frames (2.5 fps).
pub const FRAME_DT: f32 = 0.4;

/// Annotated frames per second of the protocol: one frame step is
/// [`FRAME_DT`].
pub const ANNOTATED_FPS: f64 = 2.5;

/// The frame step assumed for a file with fewer than two distinct frames
/// (it has no window anyway): the Social-GAN files' 10.
pub const DEFAULT_FRAME_STEP: u64 = 10;

/// The largest `k` that `cv-k` is chosen from (`1..=CV_K_MAX`).
pub const CV_K_MAX: usize = 7;

/// Windows per IA-TCNN forward pass.
pub const BATCH: usize = 64;

/// An agent present in all 20 frames of a window, with its ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoredAgent {
    /// Track (pedestrian) id.
    pub track_id: u64,
    /// True positions `(x, y)` in metres at the [`T_PRED`] predicted frames.
    pub future: Vec<[f32; 2]>,
}

/// One evaluation window of one file.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalWindow {
    /// Index of the window's first frame among the file's distinct frames.
    pub start: usize,
    /// The [`WINDOW_FRAMES`] frame times (seconds, `frame / step * 0.4`:
    /// `frame / 25` for the usual step of 10; [module docs](self)), ascending.
    pub frame_times: Vec<f64>,
    /// Every row of the [`T_OBS`] observed frames, in file order: the input.
    pub observed: Vec<TimedDetection>,
    /// The scored agents, by ascending track id (at least [`MIN_SCORED`]).
    pub scored: Vec<ScoredAgent>,
}

impl EvalWindow {
    /// The observed frame times, the window builder's frames.
    pub fn observed_times(&self) -> &[f64] {
        &self.frame_times[..T_OBS]
    }
}

/// A trajectory predictor under evaluation.
#[derive(Clone, Copy, Debug)]
pub enum Model<'a> {
    /// The constant-velocity baseline (`t_pred` 12, `dt` 0.4): a point
    /// forecast.
    Cv(ConstantVelocity),
    /// `CV-k`: constant velocity over the last `k` observed displacements
    /// (the predictor's `velocity_steps`); a point forecast.
    CvK(ConstantVelocity),
    /// `CV-Gauss`: CV means, isotropic sigma `a * step`.
    CvGauss(CvGauss),
    /// `CV-S`: CV means; 20 samples turn the velocity by N(0, 25 degrees).
    CvS(CvS),
    /// An IA-TCNN variant of the `xy` profile with `T_obs` 8 and `T_pred`
    /// 12, run in batches of [`BATCH`] windows.
    IaTcnn(&'a IaTcnn),
}

impl Model<'_> {
    /// `cv`, `cv-k`, `cv-gauss`, `cv-s`, or the network's variant name
    /// (`ia_tcnn`, `ia_linconv`, `ia_drestcnn`).
    pub fn name(&self) -> String {
        match self {
            Model::Cv(_) => "cv".into(),
            Model::CvK(_) => "cv-k".into(),
            Model::CvGauss(_) => "cv-gauss".into(),
            Model::CvS(_) => "cv-s".into(),
            Model::IaTcnn(net) => net.config().variant.name().into(),
        }
    }

    /// The constant-velocity predictor of a baseline's means; `None` for a
    /// network.
    pub fn baseline(&self) -> Option<&ConstantVelocity> {
        match self {
            Model::Cv(cv) | Model::CvK(cv) => Some(cv),
            Model::CvGauss(g) => Some(&g.cv),
            Model::CvS(s) => Some(&s.cv),
            Model::IaTcnn(_) => None,
        }
    }

    /// Which distribution the model predicts ([`prob`]).
    pub fn forecast_kind(&self) -> ForecastKind {
        match self {
            Model::Cv(_) | Model::CvK(_) => ForecastKind::Point,
            Model::CvGauss(_) | Model::IaTcnn(_) => ForecastKind::Gaussian,
            Model::CvS(s) => ForecastKind::Turned {
                angle_sigma_rad: s.angle_sigma_rad(),
            },
        }
    }

    /// `cv-k`'s `k`.
    pub fn cv_k(&self) -> Option<usize> {
        match self {
            Model::CvK(cv) => Some(cv.velocity_steps),
            _ => None,
        }
    }

    /// `cv-gauss`'s `a`.
    pub fn cv_sigma_a(&self) -> Option<f64> {
        match self {
            Model::CvGauss(g) => Some(f64::from(g.a)),
            _ => None,
        }
    }

    /// A baseline's prediction of `window` into `out` (made for its shape).
    fn predict_baseline(&self, window: &Window, out: &mut Prediction) -> Result<()> {
        match self {
            Model::Cv(cv) | Model::CvK(cv) => cv.predict(window, out),
            Model::CvGauss(g) => g.predict(window, out),
            Model::CvS(s) => s.predict(window, out),
            Model::IaTcnn(_) => Err(Error::invalid(
                "evaluation",
                "a network is not a baseline: run it in batches",
            )),
        }
    }
}

/// The figures of one model on one scene's test set.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneResult {
    /// Scene name (`eth`, ..., or `average` from [`average`]).
    pub scene: String,
    /// Model name ([`Model::name`]).
    pub model: String,
    /// Evaluation windows.
    pub windows: usize,
    /// Scored agents that entered the means (over all windows).
    pub agents: usize,
    /// Average displacement error, metres.
    pub ade: f64,
    /// Final displacement error, metres.
    pub fde: f64,
    /// Mean over steps of the squared distance, m² (the paper's "MSE").
    pub ade_sq: f64,
    /// `minADE_20`, `minFDE_20`, NLL and calibration ([`prob`]).
    pub prob: ProbMetrics,
    /// `cv-k`'s `k` ([`Model::cv_k`]).
    pub cv_k: Option<usize>,
    /// `cv-gauss`'s `a`, metres per step ([`Model::cv_sigma_a`]).
    pub cv_sigma_a: Option<f64>,
    /// The frame step of the scene's files when they share one (set by
    /// [`evaluate`]; `None` from [`evaluate_windows`] or for mixed steps).
    pub frame_step: Option<u64>,
    /// Scored agents that did not fit into `N_max` slots: failures, left
    /// out of the means.
    pub unscored_dropped: usize,
}

/// Running sums of the per-agent errors.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorSums {
    /// Agents added.
    pub agents: usize,
    /// Sum of the agents' ADE.
    pub ade: f64,
    /// Sum of the agents' FDE.
    pub fde: f64,
    /// Sum of the agents' squared-error ADE.
    pub ade_sq: f64,
}

impl ErrorSums {
    /// Adds one agent's errors ([`agent_errors`]).
    pub fn add(&mut self, (ade, fde, ade_sq): (f64, f64, f64)) {
        self.agents += 1;
        self.ade += ade;
        self.fde += fde;
        self.ade_sq += ade_sq;
    }

    /// `(ade, fde, ade_sq)` means; NaN without agents.
    pub fn means(&self) -> (f64, f64, f64) {
        let n = self.agents as f64;
        (self.ade / n, self.fde / n, self.ade_sq / n)
    }
}

/// One agent's `(ade, fde, ade_sq)` from its predicted and true positions
/// (same length, at least 1), computed in f64.
pub fn agent_errors(pred: &[[f32; 2]], truth: &[[f32; 2]]) -> (f64, f64, f64) {
    assert!(
        pred.len() == truth.len() && !pred.is_empty(),
        "agent_errors needs equally long, non-empty trajectories"
    );
    let mut sum = 0.0;
    let mut sum_sq = 0.0;
    let mut last = 0.0;
    for (p, t) in pred.iter().zip(truth) {
        let dx = f64::from(p[0]) - f64::from(t[0]);
        let dy = f64::from(p[1]) - f64::from(t[1]);
        let sq = dx * dx + dy * dy;
        last = sq.sqrt();
        sum += last;
        sum_sq += sq;
    }
    let n = pred.len() as f64;
    (sum / n, last, sum_sq / n)
}

/// The evaluation windows of one file ([module docs](self)), in frame order.
pub fn windows(table: &TrackTable) -> Vec<EvalWindow> {
    let times = table.times();
    if times.len() < WINDOW_FRAMES {
        return Vec::new();
    }
    let mut by_frame: Vec<Vec<usize>> = vec![Vec::new(); times.len()];
    for (i, r) in table.rows.iter().enumerate() {
        if let Ok(f) = times.binary_search_by(|t| t.total_cmp(&r.t)) {
            by_frame[f].push(i);
        }
    }
    let rows = &table.rows;
    let mut out = Vec::new();
    // Per track: (frames with a row so far, last frame counted).
    let mut seen: HashMap<u64, (usize, usize)> = HashMap::new();
    for start in 0..=times.len() - WINDOW_FRAMES {
        seen.clear();
        for (f, frame) in by_frame.iter().enumerate().skip(start).take(WINDOW_FRAMES) {
            for &i in frame {
                let e = seen
                    .entry(rows[i].detection.track_id)
                    .or_insert((0, usize::MAX));
                if e.1 != f {
                    *e = (e.0 + 1, f);
                }
            }
        }
        let mut ids: Vec<u64> = seen
            .iter()
            .filter(|(_, (n, _))| *n == WINDOW_FRAMES)
            .map(|(&id, _)| id)
            .collect();
        if ids.len() < MIN_SCORED {
            continue;
        }
        ids.sort_unstable();
        let scored = ids
            .into_iter()
            .map(|id| ScoredAgent {
                track_id: id,
                future: (start + T_OBS..start + WINDOW_FRAMES)
                    .map(|f| {
                        let r = by_frame[f]
                            .iter()
                            .map(|&i| &rows[i])
                            .find(|r| r.detection.track_id == id)
                            .expect("a scored agent has a row in every frame");
                        [r.detection.x, r.detection.y]
                    })
                    .collect(),
            })
            .collect();
        let mut obs: Vec<usize> = by_frame[start..start + T_OBS].concat();
        obs.sort_unstable();
        out.push(EvalWindow {
            start,
            frame_times: times[start..start + WINDOW_FRAMES].to_vec(),
            observed: obs.iter().map(|&i| rows[i]).collect(),
            scored,
        });
    }
    out
}

/// The test files of `scene`: every regular file in `<data_dir>/<scene>/test/`
/// whose name does not start with `.`, sorted by name.
pub fn test_files(data_dir: &Path, scene: &str) -> Result<Vec<PathBuf>> {
    split_files(data_dir, scene, "test")
}

/// The files of one part (`train`, `val` or `test`) of `scene`: every
/// regular file in `<data_dir>/<scene>/<part>/` whose name does not start
/// with `.`, sorted by name. A missing or empty folder is an error naming it.
pub fn split_files(data_dir: &Path, scene: &str, part: &str) -> Result<Vec<PathBuf>> {
    let dir = data_dir.join(scene).join(part);
    let read = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut files = Vec::new();
    for entry in read {
        let entry = entry.map_err(|e| Error::io(&dir, e))?;
        let path = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if !hidden && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("no {part} files in this folder"),
        ));
    }
    files.sort();
    Ok(files)
}

/// Reads one Social-GAN file on the protocol's clock: `t = frame / step *
/// FRAME_DT` with `step` = `frame_step` if given, else the file's most
/// common difference between consecutive distinct frame ids
/// ([`DEFAULT_FRAME_STEP`] with fewer than two frames). Returns the table
/// and the step used.
pub fn read_scene_file(path: &Path, frame_step: Option<u64>) -> Result<(TrackTable, u64)> {
    if frame_step == Some(0) {
        return Err(Error::invalid(
            path.display().to_string(),
            "the frame step must be at least 1",
        ));
    }
    // One frame per second: t is the frame id itself, exactly.
    let mut table = read_social_gan(path, 1.0)?;
    let step = frame_step
        .or_else(|| most_common_step(table.rows.iter().map(|r| r.t as u64)))
        .unwrap_or(DEFAULT_FRAME_STEP);
    // frame / (step * 2.5): for step 10 exactly the frame / 25 of the
    // Social-GAN reader, and the same number for ids scaled with the step.
    let per_second = step as f64 * ANNOTATED_FPS;
    for r in &mut table.rows {
        r.t /= per_second;
    }
    Ok((table, step))
}

/// The windows of one part of a scene, with the frame step of each file.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneData {
    /// [`windows`] of every file, file by file.
    pub windows: Vec<EvalWindow>,
    /// Every file read, with the frame step used for it.
    pub files: Vec<(PathBuf, u64)>,
}

impl SceneData {
    /// The frame step of the files when they all share one.
    pub fn frame_step(&self) -> Option<u64> {
        let first = self.files.first()?.1;
        self.files.iter().all(|f| f.1 == first).then_some(first)
    }
}

/// Reads `<data_dir>/<scene>/<part>/` ([`split_files`]) file by file with
/// [`read_scene_file`] and cuts [`windows`] from each.
pub fn load_scene(
    data_dir: &Path,
    scene: &str,
    part: &str,
    frame_step: Option<u64>,
) -> Result<SceneData> {
    let mut out = SceneData {
        windows: Vec::new(),
        files: Vec::new(),
    };
    for path in split_files(data_dir, scene, part)? {
        let (table, step) = read_scene_file(&path, frame_step)?;
        out.windows.extend(windows(&table));
        out.files.push((path, step));
    }
    Ok(out)
}

/// The evaluation windows of a scene's test set: [`windows`] of every
/// [`test_files`] file, file by file, each on its own frame step.
pub fn scene_windows(data_dir: &Path, scene: &str) -> Result<Vec<EvalWindow>> {
    Ok(load_scene(data_dir, scene, "test", None)?.windows)
}

/// Evaluates `model` on the test set of `scene` under `data_dir`
/// (`<data_dir>/<scene>/test/*`, each file on its own frame step).
/// `threads` runs IA-TCNN (the baselines are single-threaded);
/// `progress(done, total)` is called with the number of windows done after
/// every batch.
pub fn evaluate(
    scene: &str,
    data_dir: &Path,
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<SceneResult> {
    let data = load_scene(data_dir, scene, "test", None)?;
    if data.windows.is_empty() {
        return Err(Error::invalid(
            data_dir.join(scene).join("test").display().to_string(),
            "no evaluation windows (20 frames with at least 2 agents in all of them)",
        ));
    }
    let mut r = evaluate_windows(scene, &data.windows, model, threads, progress)?;
    r.frame_step = data.frame_step();
    Ok(r)
}

/// Runs `model` over `items`, building each item's window from its
/// observed detections and frame times, and hands every item with its
/// index in `items`, its built window, the prediction and its scene index
/// in that prediction to `score`. A baseline runs one item at a time with
/// a slot for every agent of the item (and with `pose` holds the last
/// observed speed and heading, [`hold_observed_speed_heading`]); a network
/// in batches ([`predict_in_batches`]). `progress(done, total)` follows
/// every [`BATCH`] items.
pub(crate) fn predict_windows<W>(
    model: &Model<'_>,
    profile: Profile,
    threads: usize,
    items: &[W],
    observed: impl Fn(&W) -> (&[TimedDetection], &[f64]),
    mut score: impl FnMut(usize, &W, &Window, &Prediction, usize) -> Result<()>,
    mut progress: impl FnMut(usize, usize),
) -> Result<()> {
    if let Model::IaTcnn(net) = model {
        return predict_in_batches(net, threads, items, observed, score, progress);
    }
    let cv = model
        .baseline()
        .ok_or_else(|| Error::invalid("evaluation", "a model that is no baseline"))?;
    let total = items.len();
    let mut built = Window::default();
    for (i, item) in items.iter().enumerate() {
        let (detections, times) = observed(item);
        let n = distinct_tracks(detections).max(1);
        WindowBuilder::new(n, times.len(), profile)?.build_into(detections, times, &mut built)?;
        let mut pred = cv.output(n, profile);
        model.predict_baseline(&built, &mut pred)?;
        if profile == Profile::Pose {
            hold_observed_speed_heading(&built, &mut pred);
        }
        score(i, item, &built, &pred, 0)?;
        if (i + 1) % BATCH == 0 || i + 1 == total {
            progress(i + 1, total);
        }
    }
    Ok(())
}

/// The number of distinct track ids among `detections`.
fn distinct_tracks(detections: &[TimedDetection]) -> usize {
    let mut ids: Vec<u64> = detections.iter().map(|d| d.detection.track_id).collect();
    ids.sort_unstable();
    ids.dedup();
    ids.len()
}

/// Runs `net` over `items` in batches of [`BATCH`] scenes, building each
/// scene's window from its observed detections and frame times, and hands
/// every item with its index in `items`, its built window, the batch's
/// prediction and its index in the batch to `score`. The unused entries of
/// the last batch are empty scenes. `progress(done, total)` follows every
/// batch.
pub(crate) fn predict_in_batches<W>(
    net: &IaTcnn,
    threads: usize,
    items: &[W],
    observed: impl Fn(&W) -> (&[TimedDetection], &[f64]),
    mut score: impl FnMut(usize, &W, &Window, &Prediction, usize) -> Result<()>,
    mut progress: impl FnMut(usize, usize),
) -> Result<()> {
    let c = net.config();
    let builder = WindowBuilder::new(c.n_max, c.t_obs, c.profile)?;
    let pool = ThreadPool::new(threads)?;
    let total = items.len();
    let batch = BATCH.min(total).max(1);
    let mut ws = net.workspace(batch);
    let mut data = vec![0.0f32; net.window_len(batch)];
    let mut mask = vec![0.0f32; net.mask_len(batch)];
    let (wl, ml) = (net.window_len(1), net.mask_len(1));
    let mut built: Vec<Window> = vec![Window::default(); batch];
    let mut done = 0;
    for (c, chunk) in items.chunks(batch).enumerate() {
        data.fill(0.0);
        mask.fill(0.0);
        for (b, item) in chunk.iter().enumerate() {
            let (detections, times) = observed(item);
            builder.build_into(detections, times, &mut built[b])?;
            data[b * wl..(b + 1) * wl].copy_from_slice(&built[b].data);
            mask[b * ml..(b + 1) * ml].copy_from_slice(&built[b].mask);
        }
        let pred = net.forward(&pool, &data, &mask, &mut ws)?;
        for (b, item) in chunk.iter().enumerate() {
            score(c * batch + b, item, &built[b], pred, b)?;
        }
        done += chunk.len();
        progress(done, total);
    }
    Ok(())
}

/// [`evaluate`] on given windows (at least one); `scene` only names the
/// result. A baseline must predict [`T_PRED`] steps [`FRAME_DT`] apart; a
/// network must be of the `xy` profile with [`T_OBS`] and [`T_PRED`].
pub fn evaluate_windows(
    scene: &str,
    windows: &[EvalWindow],
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<SceneResult> {
    if windows.is_empty() {
        return Err(Error::invalid(scene, "no evaluation windows"));
    }
    check_model(&model)?;
    let mut sums = ErrorSums::default();
    let mut prob = ProbSums::default();
    let mut dropped = 0;
    let kind = model.forecast_kind();
    predict_windows(
        &model,
        Profile::Xy,
        threads,
        windows,
        |w| (&w.observed, w.observed_times()),
        |i, w, built, pred, b| {
            dropped += score(i, w, built, pred, b, kind, &mut sums, &mut prob)?;
            Ok(())
        },
        progress,
    )?;
    if sums.agents == 0 {
        return Err(Error::invalid(
            scene,
            format!("no agent could be scored: all {dropped} scored agents were dropped"),
        ));
    }
    let (ade, fde, ade_sq) = sums.means();
    Ok(SceneResult {
        scene: scene.to_owned(),
        model: model.name(),
        windows: windows.len(),
        agents: sums.agents,
        ade,
        fde,
        ade_sq,
        prob: prob.metrics(),
        cv_k: model.cv_k(),
        cv_sigma_a: model.cv_sigma_a(),
        frame_step: None,
        unscored_dropped: dropped,
    })
}

/// Refuses a model of another shape than the ETH/UCY protocol's.
fn check_model(model: &Model<'_>) -> Result<()> {
    if let Some(cv) = model.baseline() {
        if cv.t_pred != T_PRED || (cv.dt - FRAME_DT).abs() > 1e-6 {
            return Err(Error::invalid(
                model.name(),
                format!(
                    "evaluation needs t_pred {T_PRED} and dt {FRAME_DT} s (one annotated frame), \
                     got {} and {}",
                    cv.t_pred, cv.dt
                ),
            ));
        }
        return Ok(());
    }
    if let Model::IaTcnn(net) = model {
        let c = net.config();
        if c.profile != Profile::Xy || c.t_obs != T_OBS || c.t_pred != T_PRED {
            return Err(Error::invalid(
                "ia_tcnn",
                format!(
                    "ETH/UCY evaluation needs the xy profile with t_obs {T_OBS} and \
                     t_pred {T_PRED}, got {} with t_obs {} and t_pred {}",
                    c.profile.name(),
                    c.t_obs,
                    c.t_pred
                ),
            ));
        }
    }
    Ok(())
}

/// The forecast of `slot` (scene `b` of `pred`, built as `built`) beyond
/// its means, for a model of `kind`; `sigma` and `rho` are buffers it may
/// fill.
pub(crate) fn slot_forecast<'a>(
    kind: ForecastKind,
    pred: &Prediction,
    b: usize,
    slot: usize,
    built: &Window,
    sigma: &'a mut Vec<[f32; 2]>,
    rho: &'a mut Vec<f32>,
) -> Forecast<'a> {
    match kind {
        ForecastKind::Point => Forecast::Point,
        ForecastKind::Gaussian => {
            let dims = pred.mean_dims;
            sigma.clear();
            rho.clear();
            for k in 0..pred.t_pred {
                let o = (b * pred.n_max + slot) * pred.t_pred + k;
                sigma.push([pred.sigma[o * dims], pred.sigma[o * dims + 1]]);
                rho.push(pred.rho[o]);
            }
            Forecast::Gaussian { sigma, rho }
        }
        ForecastKind::Turned { angle_sigma_rad } => {
            let origin = (0..built.t_obs)
                .rev()
                .find(|&t| built.valid(slot, t))
                .map_or([0.0; 2], |t| {
                    let f = built.feature(slot, t);
                    [f[0], f[1]]
                });
            Forecast::Turned {
                origin,
                angle_sigma_rad,
            }
        }
    }
}

/// Adds the errors of the scored agents of `w` (window `index`, built as
/// `built`, predicted as scene `b` of `pred`) to `sums` and `prob`;
/// returns how many were dropped.
#[allow(clippy::too_many_arguments)]
fn score(
    index: usize,
    w: &EvalWindow,
    built: &Window,
    pred: &Prediction,
    b: usize,
    kind: ForecastKind,
    sums: &mut ErrorSums,
    prob: &mut ProbSums,
) -> Result<usize> {
    let dims = pred.mean_dims;
    let mut dropped = 0;
    let mut xy = [[0.0f32; 2]; T_PRED];
    let (mut sigma, mut rho) = (Vec::new(), Vec::new());
    for agent in &w.scored {
        let Some(slot) = built.slots.iter().position(|&s| s == Some(agent.track_id)) else {
            if built.dropped.contains(&agent.track_id) {
                dropped += 1;
                continue;
            }
            return Err(Error::invalid(
                "evaluation",
                format!(
                    "scored agent {} of the window at frame index {} has no slot",
                    agent.track_id, w.start
                ),
            ));
        };
        for (k, p) in xy.iter_mut().enumerate() {
            let o = ((b * pred.n_max + slot) * pred.t_pred + k) * dims;
            *p = [pred.mean[o], pred.mean[o + 1]];
        }
        sums.add(agent_errors(&xy, &agent.future));
        let forecast = slot_forecast(kind, pred, b, slot, built, &mut sigma, &mut rho);
        let mut rng = agent_stream(index as u64, agent.track_id);
        prob.add(&xy, &agent.future, forecast, &mut rng);
    }
    Ok(dropped)
}

/// The average row of a table: ADE, FDE, `ade_sq` and every probabilistic
/// figure are the means over `results` (one per scene, each scene weighing
/// the same; a probabilistic figure only when every scene has it); windows,
/// agents and dropped agents are summed. `cv_k`, `cv_sigma_a` and
/// `frame_step` are kept when every scene has the same. Scene `average`;
/// the model is the common one, or `mixed`. `None` for no results.
pub fn average(results: &[SceneResult]) -> Option<SceneResult> {
    let first = results.first()?;
    let n = results.len() as f64;
    let mean = |f: fn(&SceneResult) -> f64| results.iter().map(f).sum::<f64>() / n;
    let model = if results.iter().all(|r| r.model == first.model) {
        first.model.clone()
    } else {
        "mixed".into()
    };
    let prob: Vec<ProbMetrics> = results.iter().map(|r| r.prob).collect();
    Some(SceneResult {
        scene: "average".into(),
        model,
        windows: results.iter().map(|r| r.windows).sum(),
        agents: results.iter().map(|r| r.agents).sum(),
        ade: mean(|r| r.ade),
        fde: mean(|r| r.fde),
        ade_sq: mean(|r| r.ade_sq),
        prob: ProbMetrics::mean(&prob),
        cv_k: first
            .cv_k
            .filter(|k| results.iter().all(|r| r.cv_k == Some(*k))),
        cv_sigma_a: first
            .cv_sigma_a
            .filter(|a| results.iter().all(|r| r.cv_sigma_a == Some(*a))),
        frame_step: first
            .frame_step
            .filter(|s| results.iter().all(|r| r.frame_step == Some(*s))),
        unscored_dropped: results.iter().map(|r| r.unscored_dropped).sum(),
    })
}

/// The CV-family parameters fitted on a training split ([`fit_cv`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CvFit {
    /// `cv-k`'s `k`: the one of `1..=CV_K_MAX` with the lowest ADE (the
    /// smaller on a tie).
    pub k: usize,
    /// The training ADE of `k = 1, 2, ..., CV_K_MAX`, metres.
    pub ade_by_k: Vec<f64>,
    /// `cv-gauss`'s `a`: the maximum-likelihood sigma growth per step of
    /// the CV (`k = 1`) errors, `a^2 = mean over (agent, step) of
    /// d^2 / (2 step^2)` ([`CvGauss::fit_a`]); `None` when every CV error
    /// is zero (no Gaussian fits).
    pub sigma_a: Option<f64>,
    /// Training windows.
    pub windows: usize,
    /// Scored training agents.
    pub agents: usize,
}

/// One window as [`fit_cv_family`] sees it.
pub(crate) struct FitItem<'a> {
    /// Every observed row.
    pub observed: &'a [TimedDetection],
    /// The observed frame times.
    pub times: &'a [f64],
    /// The scored agents' ids and true future positions.
    pub scored: Vec<(u64, Vec<[f32; 2]>)>,
}

/// Fits `cv-k`'s `k` and `cv-gauss`'s `a` ([`CvFit`]) on the windows of a
/// training split, with `cv` (of the protocol's `t_pred` and `dt`) as the
/// base predictor. Positions only (`xy`): a scored agent has a row in every
/// frame, so its CV velocity is the same in the `pose` profile. `what`
/// names the split in errors.
pub(crate) fn fit_cv_family<'a>(
    cv: ConstantVelocity,
    items: impl Iterator<Item = Result<FitItem<'a>>>,
    what: &str,
) -> Result<CvFit> {
    let ks: Vec<ConstantVelocity> = (1..=CV_K_MAX)
        .map(|k| cv.with_velocity_steps(k))
        .collect::<Result<_>>()?;
    let mut ade = [0.0f64; CV_K_MAX];
    let mut errors: Vec<(f64, usize)> = Vec::new();
    let (mut windows, mut agents) = (0, 0);
    let mut built = Window::default();
    for item in items {
        let item = item?;
        windows += 1;
        let n = distinct_tracks(item.observed).max(1);
        WindowBuilder::new(n, item.times.len(), Profile::Xy)?.build_into(
            item.observed,
            item.times,
            &mut built,
        )?;
        let mut pred = cv.output(n, Profile::Xy);
        for (ki, cv_k) in ks.iter().enumerate() {
            cv_k.predict(&built, &mut pred)?;
            for (id, truth) in &item.scored {
                let Some(slot) = built.slots.iter().position(|&s| s == Some(*id)) else {
                    return Err(Error::invalid(
                        what,
                        format!("scored agent {id} has no slot"),
                    ));
                };
                if truth.len() != pred.t_pred {
                    return Err(Error::invalid(
                        what,
                        format!(
                            "agent {id}: {} future steps, the baseline predicts {}",
                            truth.len(),
                            pred.t_pred
                        ),
                    ));
                }
                let xy: Vec<[f32; 2]> = (0..pred.t_pred)
                    .map(|k| {
                        let o = (slot * pred.t_pred + k) * 2;
                        [pred.mean[o], pred.mean[o + 1]]
                    })
                    .collect();
                ade[ki] += agent_errors(&xy, truth).0;
                if ki == 0 {
                    agents += 1;
                    for (k, (p, t)) in xy.iter().zip(truth).enumerate() {
                        let dx = f64::from(p[0]) - f64::from(t[0]);
                        let dy = f64::from(p[1]) - f64::from(t[1]);
                        errors.push((dx * dx + dy * dy, k + 1));
                    }
                }
            }
        }
    }
    if agents == 0 {
        return Err(Error::invalid(
            what,
            "no scored agent to fit cv-k and cv-gauss on",
        ));
    }
    let ade_by_k: Vec<f64> = ade.iter().map(|s| s / agents as f64).collect();
    let mut k = 1;
    for (i, &a) in ade_by_k.iter().enumerate() {
        if a < ade_by_k[k - 1] {
            k = i + 1;
        }
    }
    let sigma_a = CvGauss::fit_a(errors);
    Ok(CvFit {
        k,
        ade_by_k,
        sigma_a,
        windows,
        agents,
    })
}

/// Fits `cv-k` and `cv-gauss` ([`CvFit`]) on ETH/UCY windows (a scene's
/// training split: [`load_scene`] with part `train`), with the protocol's
/// CV ([`T_PRED`] steps, [`FRAME_DT`]).
pub fn fit_cv(windows: &[EvalWindow], what: &str) -> Result<CvFit> {
    let cv = ConstantVelocity::new(T_PRED, FRAME_DT)?;
    let items = windows.iter().map(|w| {
        Ok(FitItem {
            observed: &w.observed,
            times: w.observed_times(),
            scored: w
                .scored
                .iter()
                .map(|a| (a.track_id, a.future.clone()))
                .collect(),
        })
    });
    fit_cv_family(cv, items, what)
}
