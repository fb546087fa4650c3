//! The trajectory evaluator every protocol shares (ETH/UCY in
//! [`crate::eval::eth_ucy`]; L-CAS, DUT and TrajNet++ files in
//! [`crate::eval::datasets`]): one window type, one [`Predictor`] interface
//! over every model and baseline, one scoring path and one result type.
//!
//! A protocol is a source of [`TrajectoryWindow`]s and an [`EvalSpec`] (its
//! profile, `t_obs`, `t_pred` and `dt`); [`evaluate`] runs a [`Model`] over
//! the windows and scores every scored agent:
//! - deterministic figures of the predicted means: ADE, FDE and the
//!   squared-error ADE (`ade_sq`), and for the `pose` profile the mean
//!   absolute heading (degrees) and speed (m/s) errors;
//! - the probabilistic figures of [`crate::eval::prob`] (`minADE_20`,
//!   `minFDE_20`, NLL, calibration) of the `(x, y)` positions.
//!
//! The figures are means over all scored agents. A scored agent that did
//! not fit into the model's `N_max` slots is counted in
//! [`TrajectoryResult::unscored_dropped`] and left out of the means, never
//! silently. A baseline gets a slot for every agent of a window, so it
//! never drops one.

use crate::error::{Error, Result};
use crate::eval::data::{Dataset, Split};
use crate::eval::prob::{Forecast, ForecastKind, ProbMetrics, ProbSums, agent_stream};
use crate::kernels::ThreadPool;
use crate::nets::baselines::{ConstantVelocity, CvGauss, CvS, hold_observed_speed_heading};
use crate::nets::ia_tcnn::{IaTcnn, IaTcnnWorkspace, Prediction};
use crate::scene::Profile;
use crate::scene::window::{Window, WindowBuilder};
use crate::scene::{AgentClass, TimedDetection};
use std::fmt;

/// Windows per IA-TCNN forward pass (and between two progress calls).
pub const BATCH: usize = 64;

/// The largest `k` that `cv-k` is chosen from (`1..=CV_K_MAX`).
pub const CV_K_MAX: usize = 7;

/// An agent's true state at one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// Position x, metres.
    pub x: f32,
    /// Position y, metres.
    pub y: f32,
    /// Speed, m/s (`pose` protocols; 0 where the protocol has none).
    pub v: f32,
    /// Heading, radians (`pose` protocols; 0 where the protocol has none).
    pub yaw: f32,
}

impl State {
    /// The state as features: `(x, y)` or `(x, y, v, qw, qz)`.
    pub fn features(&self, profile: Profile) -> Vec<f32> {
        if profile == Profile::Pose {
            let half = f64::from(self.yaw) / 2.0;
            vec![self.x, self.y, self.v, half.cos() as f32, half.sin() as f32]
        } else {
            vec![self.x, self.y]
        }
    }
}

/// One agent seen in a window's observed samples, with its future.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentTruth {
    /// Track id (DUT cars: offset id).
    pub track_id: u64,
    /// Pedestrian, car, ...
    pub class: AgentClass,
    /// Whether the agent is scored (the protocol's rule: a row in every
    /// sample of the window, or a TrajNet++ scene's primary pedestrian).
    pub scored: bool,
    /// Its state at each predicted sample, `None` where it has no row.
    pub future: Vec<Option<State>>,
}

impl AgentTruth {
    /// The true positions `(x, y)` of every predicted sample; `None` when
    /// one is missing.
    pub fn future_xy(&self) -> Option<Vec<[f32; 2]>> {
        self.future.iter().map(|s| s.map(|s| [s.x, s.y])).collect()
    }
}

/// One evaluation or training window, of any protocol.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryWindow {
    /// The split it belongs to.
    pub split: Split,
    /// Where it comes from: `<file> frame index <i>` (ETH/UCY),
    /// `lcas scene <id>`, `intersection_NN frame <f>`, ...
    pub key: String,
    /// Observed samples (the first `t_obs` of `frame_times`).
    pub t_obs: usize,
    /// The sample times (seconds), observed then predicted, ascending.
    pub frame_times: Vec<f64>,
    /// Every row of the observed samples, in file order; for `pose` with
    /// `v` and `yaw` set by the protocol's feature rule.
    pub observed: Vec<TimedDetection>,
    /// Every agent of `observed`, by ascending track id.
    pub agents: Vec<AgentTruth>,
}

impl TrajectoryWindow {
    /// The observed sample times (the window builder's frames).
    pub fn observed_times(&self) -> &[f64] {
        &self.frame_times[..self.t_obs]
    }

    /// The scored agents, by ascending track id.
    pub fn scored(&self) -> impl Iterator<Item = &AgentTruth> {
        self.agents.iter().filter(|a| a.scored)
    }

    /// Number of scored agents.
    pub fn scored_count(&self) -> usize {
        self.scored().count()
    }
}

/// What a result was measured on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Evaluated {
    /// An ETH/UCY test scene, or any set of windows cut by that protocol
    /// under this name.
    Scene(String),
    /// The mean over ETH/UCY scenes ([`average`]).
    Average,
    /// A split of L-CAS or DUT.
    Split(Dataset, Split),
    /// A whole TrajNet++ file (split `all`).
    Trajnet,
}

impl Evaluated {
    /// The protocol's name in messages and tables: `eth_ucy`, `lcas`,
    /// `dut` or `trajnetpp`.
    pub fn dataset(&self) -> &str {
        match self {
            Evaluated::Scene(_) | Evaluated::Average => "eth_ucy",
            Evaluated::Split(d, _) => d.name(),
            Evaluated::Trajnet => "trajnetpp",
        }
    }

    /// The part: the scene, `average`, the split, or `all`.
    pub fn part(&self) -> &str {
        match self {
            Evaluated::Scene(s) => s,
            Evaluated::Average => "average",
            Evaluated::Split(_, s) => s.name(),
            Evaluated::Trajnet => "all",
        }
    }

    /// The protocol as models' error messages name it.
    fn protocol(&self) -> &str {
        match self {
            Evaluated::Scene(_) | Evaluated::Average => "ETH/UCY",
            other => other.dataset(),
        }
    }
}

impl fmt::Display for Evaluated {
    /// The scene (or `average`) alone; `<dataset> <split>` otherwise.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Evaluated::Scene(_) | Evaluated::Average => f.pad(self.part()),
            other => f.pad(&format!("{} {}", other.dataset(), other.part())),
        }
    }
}

/// What a protocol's windows are: what [`evaluate`] checks models against
/// and names results by.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSpec {
    /// The data the windows come from.
    pub evaluated: Evaluated,
    /// Feature profile.
    pub profile: Profile,
    /// Observed samples per window.
    pub t_obs: usize,
    /// Predicted samples per window.
    pub t_pred: usize,
    /// Seconds between samples.
    pub dt: f64,
}

/// A trajectory model under evaluation: what `--model` / `--weights`
/// choose. [`Model::predictor`] makes the [`Predictor`] that runs it.
#[derive(Clone, Copy, Debug)]
pub enum Model<'a> {
    /// The constant-velocity baseline: a point forecast.
    Cv(ConstantVelocity),
    /// `CV-k`: constant velocity over the last `k` observed displacements
    /// (the predictor's `velocity_steps`); a point forecast.
    CvK(ConstantVelocity),
    /// `CV-Gauss`: CV means, isotropic sigma `a * step`.
    CvGauss(CvGauss),
    /// `CV-S`: CV means; 20 samples turn the velocity by N(0, 25 degrees).
    CvS(CvS),
    /// An IA-TCNN variant (scene or agent frame), run in batches of
    /// [`BATCH`] windows.
    IaTcnn(&'a IaTcnn),
}

impl<'a> Model<'a> {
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

    /// Which distribution the model predicts ([`crate::eval::prob`]).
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

    /// The predictor of this model for windows of `profile` (a network
    /// keeps its own profile), to run over `windows` windows (a network's
    /// batch is [`BATCH`] at most) on `threads`.
    pub fn predictor(
        self,
        profile: Profile,
        threads: usize,
        windows: usize,
    ) -> Result<Box<dyn Predictor + 'a>> {
        Ok(match self {
            Model::IaTcnn(net) => Box::new(NetPredictor::new(net, threads, windows)?),
            baseline => Box::new(BaselinePredictor {
                model: baseline,
                profile,
                out: Prediction::default(),
            }),
        })
    }
}

/// What the evaluator (and every other caller that predicts windows: the
/// crossing rule, the trajectory plot) runs: a model that builds windows
/// from observed detections and predicts them, some at a time.
pub trait Predictor {
    /// The model's name in tables ([`Model::name`]).
    fn name(&self) -> String;

    /// Which distribution it predicts.
    fn forecast_kind(&self) -> ForecastKind;

    /// `cv-k`'s `k` and `cv-gauss`'s `a`, where it has them.
    fn fitted(&self) -> (Option<usize>, Option<f64>);

    /// Refuses windows of another shape than the model's.
    fn check(&self, spec: &EvalSpec) -> Result<()>;

    /// Windows per [`Predictor::predict`] call, at least 1.
    fn batch(&self) -> usize;

    /// The builder of the window of `observed` detections over `t_obs`
    /// frames: a network's `N_max` slots, a baseline's one per agent.
    fn builder(&self, observed: &[TimedDetection], t_obs: usize) -> Result<WindowBuilder>;

    /// Predicts `windows` (at most [`Predictor::batch`], built by
    /// [`Predictor::builder`]): scene `b` of the prediction is window `b`.
    fn predict(&mut self, windows: &[Window]) -> Result<&Prediction>;
}

/// A baseline of record, one window at a time with a slot for every agent;
/// for `pose` it holds the last observed speed and heading
/// ([`hold_observed_speed_heading`]).
struct BaselinePredictor<'a> {
    model: Model<'a>,
    profile: Profile,
    out: Prediction,
}

impl Predictor for BaselinePredictor<'_> {
    fn name(&self) -> String {
        self.model.name()
    }

    fn forecast_kind(&self) -> ForecastKind {
        self.model.forecast_kind()
    }

    fn fitted(&self) -> (Option<usize>, Option<f64>) {
        (self.model.cv_k(), self.model.cv_sigma_a())
    }

    fn check(&self, spec: &EvalSpec) -> Result<()> {
        let Some(cv) = self.model.baseline() else {
            return Ok(());
        };
        if cv.t_pred != spec.t_pred || (f64::from(cv.dt) - spec.dt).abs() > 1e-4 {
            return Err(Error::invalid(
                self.name(),
                format!(
                    "{} needs t_pred {} and dt {:.4} s, got {} and {}",
                    spec.evaluated.protocol(),
                    spec.t_pred,
                    spec.dt,
                    cv.t_pred,
                    cv.dt
                ),
            ));
        }
        Ok(())
    }

    fn batch(&self) -> usize {
        1
    }

    fn builder(&self, observed: &[TimedDetection], t_obs: usize) -> Result<WindowBuilder> {
        WindowBuilder::new(distinct_tracks(observed).max(1), t_obs, self.profile)
    }

    fn predict(&mut self, windows: &[Window]) -> Result<&Prediction> {
        let [window] = windows else {
            return Err(Error::invalid(
                self.name(),
                format!(
                    "a baseline predicts one window at a time, got {}",
                    windows.len()
                ),
            ));
        };
        let (n, profile, out) = (window.n_max, self.profile, &mut self.out);
        match &self.model {
            Model::Cv(cv) | Model::CvK(cv) => {
                *out = cv.output(n, profile);
                cv.predict(window, out)?;
            }
            Model::CvGauss(g) => {
                *out = g.cv.output(n, profile);
                g.predict(window, out)?;
            }
            Model::CvS(s) => {
                *out = s.cv.output(n, profile);
                s.predict(window, out)?;
            }
            Model::IaTcnn(_) => {
                return Err(Error::invalid(
                    "evaluation",
                    "a network is not a baseline: run it in batches",
                ));
            }
        }
        if self.profile == Profile::Pose {
            hold_observed_speed_heading(window, &mut self.out);
        }
        Ok(&self.out)
    }
}

/// An IA-TCNN over batches of windows; the unused scenes of a short batch
/// are empty.
struct NetPredictor<'a> {
    net: &'a IaTcnn,
    pool: ThreadPool,
    batch: usize,
    ws: IaTcnnWorkspace,
    data: Vec<f32>,
    mask: Vec<f32>,
}

impl<'a> NetPredictor<'a> {
    fn new(net: &'a IaTcnn, threads: usize, windows: usize) -> Result<Self> {
        let batch = BATCH.min(windows).max(1);
        Ok(NetPredictor {
            net,
            pool: ThreadPool::new(threads)?,
            batch,
            ws: net.workspace(batch),
            data: vec![0.0; net.window_len(batch)],
            mask: vec![0.0; net.mask_len(batch)],
        })
    }
}

impl Predictor for NetPredictor<'_> {
    fn name(&self) -> String {
        self.net.config().variant.name().into()
    }

    fn forecast_kind(&self) -> ForecastKind {
        ForecastKind::Gaussian
    }

    fn fitted(&self) -> (Option<usize>, Option<f64>) {
        (None, None)
    }

    fn check(&self, spec: &EvalSpec) -> Result<()> {
        let c = self.net.config();
        if c.profile != spec.profile || c.t_obs != spec.t_obs || c.t_pred != spec.t_pred {
            return Err(Error::invalid(
                c.variant.name(),
                format!(
                    "{} evaluation needs the {} profile with t_obs {} and t_pred {}, \
                     got {} with t_obs {} and t_pred {}",
                    spec.evaluated.protocol(),
                    spec.profile.name(),
                    spec.t_obs,
                    spec.t_pred,
                    c.profile.name(),
                    c.t_obs,
                    c.t_pred
                ),
            ));
        }
        Ok(())
    }

    fn batch(&self) -> usize {
        self.batch
    }

    fn builder(&self, _observed: &[TimedDetection], _t_obs: usize) -> Result<WindowBuilder> {
        let c = self.net.config();
        WindowBuilder::new(c.n_max, c.t_obs, c.profile)
    }

    fn predict(&mut self, windows: &[Window]) -> Result<&Prediction> {
        if windows.len() > self.batch {
            return Err(Error::invalid(
                self.name(),
                format!("{} windows in a batch of {}", windows.len(), self.batch),
            ));
        }
        let (wl, ml) = (self.net.window_len(1), self.net.mask_len(1));
        self.data.fill(0.0);
        self.mask.fill(0.0);
        for (b, w) in windows.iter().enumerate() {
            self.data[b * wl..(b + 1) * wl].copy_from_slice(&w.data);
            self.mask[b * ml..(b + 1) * ml].copy_from_slice(&w.mask);
        }
        self.net
            .forward(&self.pool, &self.data, &self.mask, &mut self.ws)
    }
}

/// The number of distinct track ids among `detections`.
fn distinct_tracks(detections: &[TimedDetection]) -> usize {
    let mut ids: Vec<u64> = detections.iter().map(|d| d.detection.track_id).collect();
    ids.sort_unstable();
    ids.dedup();
    ids.len()
}

/// Runs `predictor` over `items` in its batches, building each item's
/// window from its observed detections and frame times, and hands every
/// item with its index in `items`, its built window, the batch's
/// prediction and its scene in that prediction to `score`.
/// `progress(done, total)` follows every [`BATCH`] items and the last.
pub fn predict_windows<W>(
    predictor: &mut dyn Predictor,
    items: &[W],
    observed: impl Fn(&W) -> (&[TimedDetection], &[f64]),
    mut score: impl FnMut(usize, &W, &Window, &Prediction, usize) -> Result<()>,
    mut progress: impl FnMut(usize, usize),
) -> Result<()> {
    let total = items.len();
    let batch = predictor.batch().max(1);
    let mut built: Vec<Window> = vec![Window::default(); batch];
    let mut done = 0;
    for (c, chunk) in items.chunks(batch).enumerate() {
        for (b, item) in chunk.iter().enumerate() {
            let (detections, times) = observed(item);
            predictor.builder(detections, times.len())?.build_into(
                detections,
                times,
                &mut built[b],
            )?;
        }
        let pred = predictor.predict(&built[..chunk.len()])?;
        for (b, item) in chunk.iter().enumerate() {
            score(c * batch + b, item, &built[b], pred, b)?;
        }
        done += chunk.len();
        if done % BATCH == 0 || done == total {
            progress(done, total);
        }
    }
    Ok(())
}

/// The figures of one model on one set of windows.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryResult {
    /// What was evaluated.
    pub evaluated: Evaluated,
    /// Model name ([`Predictor::name`]; `mixed` for an average over models).
    pub model: String,
    /// Windows evaluated.
    pub windows: usize,
    /// Scored agents that entered the means.
    pub agents: usize,
    /// Average displacement error, metres.
    pub ade: f64,
    /// Final displacement error, metres.
    pub fde: f64,
    /// Mean over steps of the squared distance, m² (the paper's "MSE").
    pub ade_sq: f64,
    /// Mean absolute heading error, degrees (`pose` only).
    pub heading_deg: Option<f64>,
    /// Mean absolute speed error, m/s (`pose` only).
    pub speed_mps: Option<f64>,
    /// `minADE_20`, `minFDE_20`, NLL and calibration of the (x, y)
    /// positions ([`crate::eval::prob`]).
    pub prob: ProbMetrics,
    /// `cv-k`'s `k`.
    pub cv_k: Option<usize>,
    /// `cv-gauss`'s `a`, metres per step.
    pub cv_sigma_a: Option<f64>,
    /// The frame step of ETH/UCY files when they share one (set by
    /// [`crate::eval::eth_ucy::evaluate`]); `None` otherwise.
    pub frame_step: Option<u64>,
    /// Scored agents that did not fit into `N_max` slots: failures, left
    /// out of the means.
    pub unscored_dropped: usize,
}

/// Running sums of the per-agent errors.
#[derive(Default)]
struct Sums {
    prob: ProbSums,
    agents: usize,
    ade: f64,
    fde: f64,
    ade_sq: f64,
    heading: f64,
    speed: f64,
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

/// Absolute difference of two angles wrapped to `[0, pi]`.
pub fn angle_error(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

/// Evaluates `model` on `windows` (at least one) cut as `spec` says: a
/// baseline must have the spec's `t_pred` and `dt`, a network its
/// profile, `t_obs` and `t_pred`. `threads` runs a network (the baselines
/// are single-threaded); `progress(done, total)` follows every batch of
/// [`BATCH`] windows.
pub fn evaluate(
    spec: &EvalSpec,
    windows: &[TrajectoryWindow],
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    let mut predictor = model.predictor(spec.profile, threads, windows.len())?;
    evaluate_with(spec, windows, predictor.as_mut(), progress)
}

/// [`evaluate`] with a predictor made by the caller.
pub fn evaluate_with(
    spec: &EvalSpec,
    windows: &[TrajectoryWindow],
    predictor: &mut dyn Predictor,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    if windows.is_empty() {
        return Err(Error::invalid(
            spec.evaluated.to_string(),
            "no evaluation windows",
        ));
    }
    predictor.check(spec)?;
    let pose = spec.profile == Profile::Pose;
    let kind = predictor.forecast_kind();
    let mut sums = Sums::default();
    let mut dropped = 0;
    predict_windows(
        predictor,
        windows,
        |w| (&w.observed, w.observed_times()),
        |i, w, built, pred, b| {
            dropped += score(i, w, built, pred, b, pose, kind, &mut sums)?;
            Ok(())
        },
        progress,
    )?;
    if sums.agents == 0 {
        return Err(Error::invalid(
            spec.evaluated.to_string(),
            format!("no agent could be scored: all {dropped} scored agents were dropped"),
        ));
    }
    let n = sums.agents as f64;
    let (cv_k, cv_sigma_a) = predictor.fitted();
    Ok(TrajectoryResult {
        evaluated: spec.evaluated.clone(),
        model: predictor.name(),
        windows: windows.len(),
        agents: sums.agents,
        ade: sums.ade / n,
        fde: sums.fde / n,
        ade_sq: sums.ade_sq / n,
        heading_deg: pose.then(|| sums.heading / n),
        speed_mps: pose.then(|| sums.speed / n),
        prob: sums.prob.metrics(),
        cv_k,
        cv_sigma_a,
        frame_step: None,
        unscored_dropped: dropped,
    })
}

/// The slot of the scored agent `track_id` of window `key` in `built`:
/// `Ok(None)` when it did not fit into the slots, an error when it is
/// missing otherwise.
fn scored_slot(built: &Window, track_id: u64, key: &str) -> Result<Option<usize>> {
    if let Some(slot) = built.slots.iter().position(|&s| s == Some(track_id)) {
        return Ok(Some(slot));
    }
    if built.dropped.contains(&track_id) {
        return Ok(None);
    }
    Err(Error::invalid(
        "evaluation",
        format!("scored agent {track_id} of {key} has no slot"),
    ))
}

/// The true positions of a scored agent of window `key`, one per
/// predicted step of `pred`.
fn scored_truth(agent: &AgentTruth, key: &str, t_pred: usize) -> Result<Vec<State>> {
    if agent.future.len() != t_pred {
        return Err(Error::invalid(
            "evaluation",
            format!(
                "{key}: {} future steps, the model predicts {t_pred}",
                agent.future.len()
            ),
        ));
    }
    agent
        .future
        .iter()
        .enumerate()
        .map(|(k, s)| {
            s.ok_or_else(|| {
                Error::invalid(
                    "evaluation",
                    format!("scored agent {} of {key} lacks step {k}", agent.track_id),
                )
            })
        })
        .collect()
}

/// The predicted means `(x, y)` of `slot` in scene `b` of `pred`.
fn slot_means(pred: &Prediction, b: usize, slot: usize, out: &mut [[f32; 2]]) {
    let dims = pred.mean_dims;
    for (k, p) in out.iter_mut().enumerate() {
        let o = ((b * pred.n_max + slot) * pred.t_pred + k) * dims;
        *p = [pred.mean[o], pred.mean[o + 1]];
    }
}

/// Adds the errors of the scored agents of `w` (window `index`, built as
/// `built`, scene `b` of `pred`) to `sums`; returns how many did not fit
/// into the slots.
#[allow(clippy::too_many_arguments)]
fn score(
    index: usize,
    w: &TrajectoryWindow,
    built: &Window,
    pred: &Prediction,
    b: usize,
    pose: bool,
    kind: ForecastKind,
    sums: &mut Sums,
) -> Result<usize> {
    let dims = pred.mean_dims;
    let mut dropped = 0;
    let (mut sigma, mut rho) = (Vec::new(), Vec::new());
    let mut xy = vec![[0.0f32; 2]; pred.t_pred];
    for agent in w.scored() {
        let Some(slot) = scored_slot(built, agent.track_id, &w.key)? else {
            dropped += 1;
            continue;
        };
        let states = scored_truth(agent, &w.key, pred.t_pred)?;
        let truth: Vec<[f32; 2]> = states.iter().map(|s| [s.x, s.y]).collect();
        slot_means(pred, b, slot, &mut xy);
        let (ade, fde, ade_sq) = agent_errors(&xy, &truth);
        if pose {
            let (mut heading, mut speed) = (0.0, 0.0);
            for (k, s) in states.iter().enumerate() {
                let o = (b * pred.n_max + slot) * pred.t_pred + k;
                let yaw = 2.0 * f64::from(pred.quat[o * 2 + 1]).atan2(f64::from(pred.quat[o * 2]));
                heading += angle_error(yaw, f64::from(s.yaw)).to_degrees();
                speed += (f64::from(pred.mean[o * dims + 2]) - f64::from(s.v)).abs();
            }
            let steps = pred.t_pred as f64;
            sums.heading += heading / steps;
            sums.speed += speed / steps;
        }
        let forecast = slot_forecast(kind, pred, b, slot, built, &mut sigma, &mut rho);
        let mut rng = agent_stream(index as u64, agent.track_id);
        sums.prob.add(&xy, &truth, forecast, &mut rng);
        sums.agents += 1;
        sums.ade += ade;
        sums.fde += fde;
        sums.ade_sq += ade_sq;
    }
    Ok(dropped)
}

/// The forecast of `slot` (scene `b` of `pred`, built as `built`) beyond
/// its means, for a model of `kind`; `sigma` and `rho` are buffers it may
/// fill.
fn slot_forecast<'a>(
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

/// The average row of a table: ADE, FDE, `ade_sq` and every probabilistic
/// figure are the means over `results` (one per scene, each scene weighing
/// the same; a probabilistic figure only when every scene has it; heading
/// and speed when every result has them); windows, agents and dropped
/// agents are summed. `cv_k`, `cv_sigma_a` and `frame_step` are kept when
/// every result has the same. [`Evaluated::Average`]; the model is the
/// common one, or `mixed`. `None` for no results.
pub fn average(results: &[TrajectoryResult]) -> Option<TrajectoryResult> {
    let first = results.first()?;
    let n = results.len() as f64;
    let mean = |f: fn(&TrajectoryResult) -> f64| results.iter().map(f).sum::<f64>() / n;
    let mean_opt = |f: fn(&TrajectoryResult) -> Option<f64>| {
        let all: Option<Vec<f64>> = results.iter().map(f).collect();
        all.map(|v| v.iter().sum::<f64>() / n)
    };
    let model = if results.iter().all(|r| r.model == first.model) {
        first.model.clone()
    } else {
        "mixed".into()
    };
    let prob: Vec<ProbMetrics> = results.iter().map(|r| r.prob).collect();
    Some(TrajectoryResult {
        evaluated: Evaluated::Average,
        model,
        windows: results.iter().map(|r| r.windows).sum(),
        agents: results.iter().map(|r| r.agents).sum(),
        ade: mean(|r| r.ade),
        fde: mean(|r| r.fde),
        ade_sq: mean(|r| r.ade_sq),
        heading_deg: mean_opt(|r| r.heading_deg),
        speed_mps: mean_opt(|r| r.speed_mps),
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

/// Fits `cv-k`'s `k` and `cv-gauss`'s `a` ([`CvFit`]) on `windows` (a
/// training split, or with `--fit-on-eval` the evaluated file itself) with
/// a CV of `t_pred` steps `dt` seconds apart. Positions only (`xy`): a
/// scored agent has a row in every frame, so its CV velocity is the same
/// in the `pose` profile. `what` names the windows in errors.
pub fn fit_cv(windows: &[TrajectoryWindow], t_pred: usize, dt: f64, what: &str) -> Result<CvFit> {
    let cv = ConstantVelocity::new(t_pred, dt as f32)?;
    let mut ade = [0.0f64; CV_K_MAX];
    let mut errors: Vec<(f64, usize)> = Vec::new();
    let mut agents = 0;
    let mut xy = vec![[0.0f32; 2]; t_pred];
    for (ki, sum) in ade.iter_mut().enumerate() {
        let model = Model::CvK(cv.with_velocity_steps(ki + 1)?);
        let mut predictor = model.predictor(Profile::Xy, 1, windows.len())?;
        predict_windows(
            predictor.as_mut(),
            windows,
            |w| (&w.observed, w.observed_times()),
            |_, w, built, pred, b| {
                for agent in w.scored() {
                    let Some(slot) = scored_slot(built, agent.track_id, &w.key)? else {
                        return Err(Error::invalid(
                            what,
                            format!("scored agent {} has no slot", agent.track_id),
                        ));
                    };
                    let truth = agent.future_xy().ok_or_else(|| {
                        Error::invalid(
                            what,
                            format!("scored agent {} of {} lacks a step", agent.track_id, w.key),
                        )
                    })?;
                    if truth.len() != t_pred {
                        return Err(Error::invalid(
                            what,
                            format!(
                                "agent {}: {} future steps, the baseline predicts {t_pred}",
                                agent.track_id,
                                truth.len()
                            ),
                        ));
                    }
                    slot_means(pred, b, slot, &mut xy);
                    *sum += agent_errors(&xy, &truth).0;
                    if ki == 0 {
                        agents += 1;
                        for (k, (p, t)) in xy.iter().zip(&truth).enumerate() {
                            let dx = f64::from(p[0]) - f64::from(t[0]);
                            let dy = f64::from(p[1]) - f64::from(t[1]);
                            errors.push((dx * dx + dy * dy, k + 1));
                        }
                    }
                }
                Ok(())
            },
            |_, _| {},
        )?;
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
        windows: windows.len(),
        agents,
    })
}
