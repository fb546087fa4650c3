//! `streetcross eval-trajectories`: the ETH/UCY table (Social-GAN protocol)
//! for an IA-TCNN model or a baseline of record (`cv`, `cv-k`, `cv-gauss`,
//! `cv-s`), the L-CAS and DUT splits (`--dataset lcas|dut`) and any
//! TrajNet++ file (`--dataset trajnetpp`, [`streetcross::eval::datasets`]).
//! The library does the work; this file reads options, fits the baselines
//! where they need it and prints.

use std::path::{Path, PathBuf};

use super::args::Args;
use super::error::{CliError, Result};
use super::with_progress;
use serde_json::{Value, json};
use streetcross::eval::datasets::{
    self, Dataset, Split, TRAJNET_T_OBS, TRAJNET_T_PRED, TrajnetOptions,
};
use streetcross::eval::eth_ucy::{self, FRAME_DT, SCENES, T_PRED};
use streetcross::eval::prob::ProbMetrics;
use streetcross::eval::trajectory::{self, CV_K_MAX, CvFit, Model, TrajectoryResult};
use streetcross::nets::Network;
use streetcross::nets::baselines::{ConstantVelocity, CvGauss, CvS};
use streetcross::nets::config::Variant;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::{Error, Isa};

/// The shipped copy of the five test scenes.
pub(super) const DEFAULT_DATA: &str = "data/eth_ucy";

/// Where the project keeps the L-CAS and DUT data, relative to the repo.
const SHARED_DATA: &str = "../shared/data";

/// Where the project keeps the ETH/UCY training splits, relative to the repo.
pub(super) const SHARED_ETH_UCY: &str = "../shared/data/eth_ucy";

/// The data folder of `--dataset lcas|dut`: `--data DIR`, else
/// `../shared/data` from the current folder, else from the source tree.
pub(super) fn shared_data_dir(given: Option<String>, dataset: Dataset) -> Result<PathBuf> {
    if let Some(dir) = given {
        return Ok(PathBuf::from(dir));
    }
    let candidates = [
        PathBuf::from(SHARED_DATA),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(SHARED_DATA),
    ];
    for dir in &candidates {
        if datasets::locate(dataset, dir).is_ok() {
            return Ok(dir.clone());
        }
    }
    // The error names the expected file and where to get it.
    datasets::locate(dataset, &candidates[0])?;
    Ok(candidates[0].clone())
}

/// `--dataset lcas|dut` as a [`Dataset`].
pub(super) fn dataset_option(name: &str) -> Result<Dataset> {
    Dataset::from_name(name).ok_or_else(|| {
        CliError::Usage(format!(
            "--dataset {name:?}: expected eth_ucy, lcas, dut or trajnetpp"
        ))
    })
}

/// `--split` as a [`Split`].
pub(super) fn split_option(name: &str, allowed: &[Split]) -> Result<Split> {
    Split::from_name(name)
        .filter(|s| allowed.contains(s))
        .ok_or_else(|| {
            let names: Vec<&str> = allowed.iter().map(|s| s.name()).collect();
            CliError::Usage(format!("--split {name:?}: expected {}", names.join(" or ")))
        })
}

/// The trained leave-one-out models shipped with the repository:
/// `<dir>/<scene>/<variant>.safetensors`.
const SHIPPED_ETH_UCY_WEIGHTS: &str = "weights/eth_ucy";

/// The baselines of record, by their `--model` name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Baseline {
    Cv,
    CvK,
    CvGauss,
    CvS,
}

impl Baseline {
    const ALL: [Baseline; 4] = [
        Baseline::Cv,
        Baseline::CvK,
        Baseline::CvGauss,
        Baseline::CvS,
    ];

    fn name(self) -> &'static str {
        match self {
            Baseline::Cv => "cv",
            Baseline::CvK => "cv-k",
            Baseline::CvGauss => "cv-gauss",
            Baseline::CvS => "cv-s",
        }
    }

    fn from_name(name: &str) -> Option<Baseline> {
        Self::ALL.into_iter().find(|b| b.name() == name)
    }

    /// Whether it has a parameter fitted on a training split.
    fn fitted(self) -> bool {
        matches!(self, Baseline::CvK | Baseline::CvGauss)
    }
}

/// `cv|cv-k|cv-gauss|cv-s`, for messages.
fn baseline_names() -> String {
    Baseline::ALL.map(Baseline::name).join("|")
}

/// `--cv-k`, `--cv-sigma-a` and `--fit-on-eval`: a baseline's parameter
/// given instead of fitted, or fitted on the evaluated data.
#[derive(Clone, Copy, Debug, Default)]
struct BaselineParams {
    k: Option<usize>,
    sigma_a: Option<f32>,
    fit_on_eval: bool,
}

impl BaselineParams {
    /// Reads the three options; checks they belong to `model`.
    fn parse(args: &mut Args, model: Option<Baseline>) -> Result<BaselineParams> {
        let k = args
            .opt("cv-k")
            .map(|v| match v.parse::<usize>() {
                Ok(k) if (1..=CV_K_MAX).contains(&k) => Ok(k),
                _ => Err(CliError::Usage(format!(
                    "--cv-k {v:?}: expected a whole number from 1 to {CV_K_MAX}"
                ))),
            })
            .transpose()?;
        let sigma_a = args
            .opt("cv-sigma-a")
            .map(|v| match v.parse::<f32>() {
                Ok(a) if a.is_finite() && a > 0.0 => Ok(a),
                _ => Err(CliError::Usage(format!(
                    "--cv-sigma-a {v:?}: expected a number > 0 (metres per step)"
                ))),
            })
            .transpose()?;
        let fit_on_eval = args.switch("fit-on-eval");
        if k.is_some() && model != Some(Baseline::CvK) {
            return Err(CliError::Usage("--cv-k is for --model cv-k".into()));
        }
        if sigma_a.is_some() && model != Some(Baseline::CvGauss) {
            return Err(CliError::Usage(
                "--cv-sigma-a is for --model cv-gauss".into(),
            ));
        }
        if fit_on_eval && !model.is_some_and(Baseline::fitted) {
            return Err(CliError::Usage(
                "--fit-on-eval is for --model cv-k or cv-gauss".into(),
            ));
        }
        if fit_on_eval && (k.is_some() || sigma_a.is_some()) {
            return Err(CliError::Usage(
                "give the parameter (--cv-k / --cv-sigma-a) or --fit-on-eval, not both".into(),
            ));
        }
        Ok(BaselineParams {
            k,
            sigma_a,
            fit_on_eval,
        })
    }

    /// Refuses `--fit-on-eval` where the data has a training split
    /// (`training` says so).
    fn refuse_fit_on_eval(&self, training: &str) -> Result<()> {
        if self.fit_on_eval {
            return Err(CliError::Usage(format!(
                "--fit-on-eval: {training}; --fit-on-eval is for --dataset trajnetpp"
            )));
        }
        Ok(())
    }

    /// Whether `model` still needs a fit.
    fn needs_fit(&self, model: Baseline) -> bool {
        match model {
            Baseline::CvK => self.k.is_none(),
            Baseline::CvGauss => self.sigma_a.is_none(),
            Baseline::Cv | Baseline::CvS => false,
        }
    }
}

/// Where a fitted parameter came from, for notes and the JSON.
struct FitSource {
    /// `eth/train`, `lcas train`, `this file`, ...
    label: String,
    fit: CvFit,
}

/// The baseline `model` around `cv`, its parameter from `params` or `fit`.
fn baseline_model(
    model: Baseline,
    cv: ConstantVelocity,
    params: &BaselineParams,
    fit: Option<&FitSource>,
) -> Result<Model<'static>> {
    let fitted = || {
        fit.map(|f| &f.fit)
            .ok_or_else(|| CliError::Usage(format!("{} needs a fitted parameter", model.name())))
    };
    Ok(match model {
        Baseline::Cv => Model::Cv(cv),
        Baseline::CvS => Model::CvS(CvS::new(cv)),
        Baseline::CvK => {
            let k = match params.k {
                Some(k) => k,
                None => fitted()?.k,
            };
            Model::CvK(cv.with_velocity_steps(k)?)
        }
        Baseline::CvGauss => {
            let a = match params.sigma_a {
                Some(a) => a,
                None => fitted()?.sigma_a.ok_or_else(|| {
                    let on = fit.map_or("", |f| f.label.as_str());
                    Error::invalid(
                        on,
                        "the CV errors are all zero here: no sigma growth can be fitted \
                         (give --cv-sigma-a A)",
                    )
                })? as f32,
            };
            Model::CvGauss(CvGauss::new(cv, a)?)
        }
    })
}

/// Says on stderr what was fitted for `model`, where, and what it scored.
fn fit_note(label: &str, model: Baseline, src: &FitSource) {
    let f = &src.fit;
    let by_k: Vec<String> = f
        .ade_by_k
        .iter()
        .enumerate()
        .map(|(i, a)| format!("{}:{a:.4}", i + 1))
        .collect();
    let what = match model {
        Baseline::CvK => format!(
            "k = {} (lowest ADE; train ADE by k {})",
            f.k,
            by_k.join(" ")
        ),
        _ => match f.sigma_a {
            Some(a) => format!("a = {a:.5} m per step (maximum likelihood)"),
            None => "no a: every CV error is zero".into(),
        },
    };
    eprintln!(
        "{label}: {} fitted on {} ({} windows, {} agents): {what}",
        model.name(),
        src.label,
        f.windows,
        f.agents
    );
}

/// What `eval-trajectories` evaluates on ETH/UCY.
enum EthUcyModels {
    /// A baseline of record.
    Baseline(Baseline),
    /// One weight file for every scene.
    One(Box<IaTcnn>),
    /// Leave-one-out: each scene's own model, `<dir>/<scene>/<variant>.safetensors`.
    PerScene { dir: PathBuf, variant: String },
}

/// The IA-TCNN variants that `--model` accepts besides the baselines:
/// their config names, joined by `separator`.
fn variant_names(separator: &str) -> String {
    Variant::ALL.map(Variant::name).join(separator)
}

/// `--weights W` (a file, or a folder of per-scene models) and `--model`
/// (a baseline, or the variant to take from that folder, by default the
/// shipped one).
fn eth_ucy_models(
    weights: Option<String>,
    model: Option<String>,
    isa: Isa,
) -> Result<EthUcyModels> {
    if let Some(m) = &model
        && Baseline::from_name(m).is_none()
        && Variant::from_name(m).is_none()
    {
        return Err(CliError::Usage(format!(
            "--model {m:?}: expected {} or one of {}",
            baseline_names(),
            variant_names(", ")
        )));
    }
    let baseline = model.as_deref().and_then(Baseline::from_name);
    match (weights, model) {
        (None, None) => Err(CliError::Usage(format!(
            "missing --weights W or --model {}|{}",
            baseline_names(),
            variant_names("|")
        ))),
        (Some(_), Some(m)) if baseline.is_some() => Err(CliError::Usage(format!(
            "--model {m} is a built-in baseline: give it without --weights"
        ))),
        (None, Some(_)) if baseline.is_some() => {
            Ok(EthUcyModels::Baseline(baseline.expect("checked")))
        }
        (None, Some(variant)) => {
            // Checked before any data is read: only ia_tcnn is shipped. A
            // variant trained for some scenes only fails on the missing one.
            let dir = shipped_weights_dir();
            let files: Vec<String> = SCENES
                .iter()
                .map(|scene| per_scene_file(&dir, scene, &variant))
                .collect();
            if files.iter().all(|f| !Path::new(f).exists()) {
                return Err(not_shipped(&variant, &files[0]));
            }
            Ok(EthUcyModels::PerScene { dir, variant })
        }
        (Some(w), variant) if Path::new(&w).is_dir() => Ok(EthUcyModels::PerScene {
            dir: PathBuf::from(w),
            variant: variant.unwrap_or_else(|| Variant::IaTcnn.name().into()),
        }),
        (Some(w), None) => Ok(EthUcyModels::One(Box::new(load_ia_tcnn(&w, isa)?))),
        (Some(w), Some(_)) => Err(CliError::Usage(format!(
            "--weights {w} is a file: --model picks a variant only from a folder of \
             per-scene models (<folder>/<scene>/<variant>.safetensors)"
        ))),
    }
}

/// `weights/eth_ucy` from the current folder, else from the source tree.
fn shipped_weights_dir() -> PathBuf {
    let here = PathBuf::from(SHIPPED_ETH_UCY_WEIGHTS);
    if here.is_dir() {
        return here;
    }
    let tree = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_ETH_UCY_WEIGHTS);
    if tree.is_dir() { tree } else { here }
}

/// The error for a `--model` variant whose trained weights the repository
/// does not ship (only `ia_tcnn` is): how to train them and point at them.
fn not_shipped(variant: &str, file: &str) -> CliError {
    Error::invalid(
        file,
        format!(
            "trained {variant} weights are not shipped (weights/eth_ucy holds ia_tcnn only). \
             Train them with `python3 tools/train_ia_tcnn.py --scene all --variant {variant}` \
             (see tools/README.md; it writes weights/eth_ucy/<scene>/{variant}.safetensors), \
             or pass a folder of your own with --weights DIR --model {variant}"
        ),
    )
    .into()
}

/// A scene's model in a folder of leave-one-out models.
fn per_scene_file(dir: &Path, scene: &str, variant: &str) -> String {
    dir.join(scene)
        .join(format!("{variant}.safetensors"))
        .to_string_lossy()
        .into_owned()
}

/// Loads IA-TCNN weights, refusing other networks.
fn load_ia_tcnn(w: &str, isa: Isa) -> Result<IaTcnn> {
    match Network::load(w, isa)? {
        Network::IaTcnn(n) => Ok(n),
        Network::Attenet(_) | Network::Arcp(_) | Network::Ncp(_) | Network::Forest(_) => {
            Err(CliError::Usage(format!(
                "{w} is not an IA-TCNN model: eval-trajectories takes ia_tcnn weights"
            )))
        }
    }
}

/// `--frame-step N`: a whole number >= 1, or `None`.
fn frame_step_option(args: &mut Args) -> Result<Option<u64>> {
    args.opt("frame-step")
        .map(|v| match v.parse::<u64>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(CliError::Usage(format!(
                "--frame-step {v:?}: expected a whole number >= 1 (frame ids per annotated frame)"
            ))),
        })
        .transpose()
}

/// `--sigma-floor F`: an uncertainty floor (metres per step,
/// `docs/contract.md#uncertainty-floor`) in place of the model files' own,
/// to evaluate a floor without rewriting them. IA-TCNN models only.
fn sigma_floor_option(args: &mut Args, baseline: bool) -> Result<Option<f32>> {
    let floor = args
        .opt("sigma-floor")
        .map(|v| match v.parse::<f32>() {
            Ok(f) if f.is_finite() && f >= 0.0 => Ok(f),
            _ => Err(CliError::Usage(format!(
                "--sigma-floor {v:?}: expected a number >= 0 (metres per step)"
            ))),
        })
        .transpose()?;
    if floor.is_some() && baseline {
        return Err(CliError::Usage(
            "--sigma-floor is for IA-TCNN models (--weights, or --model ia_tcnn|ia_linconv|ia_drestcnn)"
                .into(),
        ));
    }
    Ok(floor)
}

/// `net` with the `--sigma-floor` override, if one was given.
fn with_sigma_floor(mut net: IaTcnn, floor: Option<f32>) -> Result<IaTcnn> {
    if let Some(f) = floor {
        net.set_sigma_floor(f)?;
    }
    Ok(net)
}

/// The folder holding `<scene>/train/` for fitting a baseline on ETH/UCY:
/// `--train-data DIR`; else `--data` when it has `<scene>/train/`; else
/// `../shared/data/eth_ucy` from the current folder or the source tree.
fn eth_ucy_train_dir(given: Option<&str>, data: &Path, scene: &str) -> Result<PathBuf> {
    let has = |dir: &Path| dir.join(scene).join("train").is_dir();
    if let Some(dir) = given {
        let dir = PathBuf::from(dir);
        if has(&dir) {
            return Ok(dir);
        }
        return Err(Error::invalid(
            dir.join(scene).join("train").display().to_string(),
            "no such folder: --train-data must hold <scene>/train/ (the Social-GAN layout)",
        )
        .into());
    }
    let candidates = [
        data.to_path_buf(),
        PathBuf::from(SHARED_ETH_UCY),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(SHARED_ETH_UCY),
    ];
    candidates.into_iter().find(|d| has(d)).ok_or_else(|| {
        Error::invalid(
            format!("{scene}/train"),
            format!(
                "cv-k and cv-gauss are fitted on the scene's training split, found neither in \
                 {} nor in {SHARED_ETH_UCY}; give --train-data DIR (a folder with \
                 <scene>/train/) or the parameter itself (--cv-k K, --cv-sigma-a A)",
                data.display()
            ),
        )
        .into()
    })
}

/// The options every `eval-trajectories` data set reads after its own:
/// the output form, the engine's threads and ISA, and the baseline's
/// parameters or the network's uncertainty floor; then no other option or
/// argument may remain.
struct RunOptions {
    as_json: bool,
    threads: usize,
    isa: Isa,
    baseline: Option<Baseline>,
    params: BaselineParams,
    sigma_floor: Option<f32>,
}

impl RunOptions {
    /// Reads them for `--model model_name`, and checks nothing is left.
    fn parse(args: &mut Args, model_name: Option<&str>) -> Result<RunOptions> {
        let as_json = args.switch("json");
        let threads = super::threads_option(args)?;
        let isa = super::isa_option(args)?;
        let baseline = model_name.and_then(Baseline::from_name);
        let params = BaselineParams::parse(args, baseline)?;
        let sigma_floor = sigma_floor_option(args, baseline.is_some())?;
        args.finish()?;
        if let Some(extra) = args.positionals().first() {
            return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
        }
        Ok(RunOptions {
            as_json,
            threads,
            isa,
            baseline,
            params,
            sigma_floor,
        })
    }
}

/// Runs `eval-trajectories`.
pub fn eval_trajectories(mut args: Args) -> Result<()> {
    let dataset = args.opt("dataset").unwrap_or_else(|| "eth_ucy".into());
    match dataset.as_str() {
        "eth_ucy" => eval_eth_ucy(args),
        "trajnetpp" => eval_trajnet(args),
        other => eval_dataset(args, dataset_option(other)?),
    }
}

/// Refuses options that belong to another `--dataset`.
fn refuse(args: &mut Args, names: &[&str], why: &str) -> Result<()> {
    for name in names {
        if let Some(v) = args.opt(name) {
            return Err(CliError::Usage(format!("--{name} {v:?}: {why}")));
        }
    }
    Ok(())
}

/// `eval-trajectories` on the ETH/UCY scenes.
fn eval_eth_ucy(mut args: Args) -> Result<()> {
    if let Some(split) = args.opt("split") {
        return Err(CliError::Usage(format!(
            "--split {split:?}: ETH/UCY is evaluated on its test scenes (--scene); \
             --split is for --dataset lcas|dut"
        )));
    }
    refuse(
        &mut args,
        &["t-obs", "t-pred"],
        "ETH/UCY windows are 8 observed + 12 predicted; --t-obs/--t-pred are for --dataset trajnetpp",
    )?;
    let scene = args.req("scene")?;
    let weights = args.opt("weights");
    let model_name = args.opt("model");
    let data = args.opt("data").unwrap_or_else(|| DEFAULT_DATA.into());
    let train_data = args.opt("train-data");
    let frame_step = frame_step_option(&mut args)?;
    let RunOptions {
        as_json,
        threads,
        isa,
        baseline: _,
        params,
        sigma_floor,
    } = RunOptions::parse(&mut args, model_name.as_deref())?;
    params.refuse_fit_on_eval(
        "ETH/UCY scenes have training splits (<scene>/train/), and cv-k and cv-gauss are \
         fitted on them",
    )?;

    let scenes: Vec<&str> = match scene.as_str() {
        "all" => SCENES.to_vec(),
        s if SCENES.contains(&s) => vec![s],
        other => {
            return Err(CliError::Usage(format!(
                "--scene {other:?}: expected one of {}, or all",
                SCENES.join(", ")
            )));
        }
    };
    let source = match eth_ucy_models(weights, model_name, isa)? {
        EthUcyModels::One(net) => EthUcyModels::One(Box::new(with_sigma_floor(*net, sigma_floor)?)),
        other => other,
    };
    let data = Path::new(&data);
    let mut results = Vec::new();
    if !as_json {
        println!("{}", scene_header());
    }
    for scene in scenes {
        let net;
        let mut fit = None;
        let model = match &source {
            EthUcyModels::Baseline(b) => {
                let cv = ConstantVelocity::new(T_PRED, FRAME_DT)?;
                if params.needs_fit(*b) {
                    let dir = eth_ucy_train_dir(train_data.as_deref(), data, scene)?;
                    let train =
                        eth_ucy::load_scene(&dir, scene, "train", frame_step, eth_ucy::MIN_SCORED)?;
                    let label = format!("{}", dir.join(scene).join("train").display());
                    let src = FitSource {
                        fit: eth_ucy::fit_cv(&train.windows, &label)?,
                        label,
                    };
                    fit_note(scene, *b, &src);
                    fit = Some(src);
                }
                baseline_model(*b, cv, &params, fit.as_ref())?
            }
            EthUcyModels::One(n) => Model::IaTcnn(n),
            EthUcyModels::PerScene { dir, variant } => {
                net = with_sigma_floor(
                    load_ia_tcnn(&per_scene_file(dir, scene, variant), isa)?,
                    sigma_floor,
                )?;
                Model::IaTcnn(&net)
            }
        };
        let test = eth_ucy::load_scene(data, scene, "test", frame_step, eth_ucy::MIN_SCORED)?;
        note_frame_steps(scene, &test.files, frame_step);
        if test.windows.is_empty() {
            return Err(Error::invalid(
                data.join(scene).join("test").display().to_string(),
                "no evaluation windows (20 frames with at least 2 agents in all of them)",
            )
            .into());
        }
        let mut r = with_progress(scene, "windows", |progress| {
            eth_ucy::evaluate_windows(scene, &test.windows, model, threads, progress)
        })?;
        r.frame_step = test.frame_step();
        warn_unscored(scene, r.unscored_dropped);
        print_row(&r, fit.as_ref().map(|f| f.label.as_str()), as_json);
        results.push(r);
    }
    if results.len() > 1
        && let Some(avg) = trajectory::average(&results)
    {
        print_row(&avg, None, as_json);
    }
    Ok(())
}

/// Says on stderr which frame step a file was read with, when it is not
/// the usual 10 and was taken from the data.
fn note_frame_steps(label: &str, files: &[(PathBuf, u64)], given: Option<u64>) {
    if given.is_some() {
        return;
    }
    for (path, step) in files {
        if *step != eth_ucy::DEFAULT_FRAME_STEP {
            eprintln!(
                "{label}: {}: frame ids step by {step} (most common difference): one step = {FRAME_DT} s",
                path.display()
            );
        }
    }
}

/// A number with `prec` decimals, or `-`.
fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.prec$}"))
}

/// A share as a percentage with one decimal, or `-`.
fn pct(v: Option<f64>) -> String {
    opt(v.map(|v| v * 100.0), 1)
}

/// The fitted or given parameter of a baseline, for the `fit` column.
fn param_text(cv_k: Option<usize>, cv_sigma_a: Option<f64>) -> String {
    match (cv_k, cv_sigma_a) {
        (Some(k), _) => format!("k={k}"),
        (None, Some(a)) => format!("a={a:.4}"),
        (None, None) => "-".into(),
    }
}

/// The columns every table has: model, windows, agents, ADE, FDE.
fn figures_header() -> String {
    format!(
        "{:<12} {:>8} {:>8} {:>8} {:>8}",
        "model", "windows", "agents", "ADE", "FDE"
    )
}

/// A result's cells of [`figures_header`].
fn figures_cells(r: &TrajectoryResult) -> String {
    format!(
        "{:<12} {:>8} {:>8} {:>8.3} {:>8.3}",
        r.model, r.windows, r.agents, r.ade, r.fde
    )
}

/// The probabilistic columns' header.
fn prob_header() -> String {
    format!(
        "{:>8} {:>8} {:>8} {:>7} {:>7}",
        "minADE20", "minFDE20", "NLL", "cal1s%", "cal2s%"
    )
}

/// The probabilistic columns of a row.
fn prob_cells(m: &ProbMetrics) -> String {
    format!(
        "{:>8} {:>8} {:>8} {:>7} {:>7}",
        opt(m.min_ade_20, 3),
        opt(m.min_fde_20, 3),
        opt(m.nll, 3),
        pct(m.calib_1sigma),
        pct(m.calib_2sigma)
    )
}

/// The JSON fields every result has (`null` where a figure is undefined),
/// with `fit_source`, where a baseline's parameter was fitted.
fn result_json(r: &TrajectoryResult, fit_source: Option<&str>) -> Value {
    let m = &r.prob;
    json!({
        "model": r.model,
        "windows": r.windows,
        "agents": r.agents,
        "ade": r.ade,
        "fde": r.fde,
        "unscored_dropped": r.unscored_dropped,
        "min_ade_20": m.min_ade_20,
        "min_fde_20": m.min_fde_20,
        "nll": m.nll,
        "calib_1sigma": m.calib_1sigma,
        "calib_2sigma": m.calib_2sigma,
        "cv_k": r.cv_k,
        "cv_sigma_a": r.cv_sigma_a,
        "fit_source": fit_source,
    })
}

/// The ETH/UCY table's header line.
fn scene_header() -> String {
    format!(
        "{:<8} {} {:>8} {} fit",
        "scene",
        figures_header(),
        "ADE_sq",
        prob_header()
    )
}

fn print_row(r: &TrajectoryResult, fit_source: Option<&str>, as_json: bool) {
    if as_json {
        let mut doc = result_json(r, fit_source);
        doc["scene"] = json!(r.evaluated.part());
        doc["ade_sq"] = json!(r.ade_sq);
        doc["frame_step"] = json!(r.frame_step);
        println!("{doc}");
    } else {
        println!(
            "{:<8} {} {:>8.3} {} {}",
            r.evaluated.part(),
            figures_cells(r),
            r.ade_sq,
            prob_cells(&r.prob),
            param_text(r.cv_k, r.cv_sigma_a)
        );
    }
}

/// The `--model` / `--weights` choice of `--dataset lcas|dut|trajnetpp`.
enum DatasetModel {
    Baseline(Baseline),
    Net(Box<IaTcnn>),
}

/// Reads `--weights` / `--model` (and applies `--sigma-floor`) for a data
/// set evaluation.
fn dataset_model(
    weights: Option<String>,
    model: Option<String>,
    isa: Isa,
    sigma_floor: Option<f32>,
) -> Result<DatasetModel> {
    match (weights, model) {
        (Some(_), Some(_)) => Err(CliError::Usage("give --weights or --model, not both".into())),
        (None, None) => Err(CliError::Usage(format!(
            "missing --weights W or --model {}",
            baseline_names()
        ))),
        (None, Some(m)) => Baseline::from_name(&m).map(DatasetModel::Baseline).ok_or_else(|| {
            CliError::Usage(format!(
                "--model {m:?}: the built-in models are {} (an IA-TCNN model comes with --weights W)",
                baseline_names()
            ))
        }),
        (Some(w), None) => Ok(DatasetModel::Net(Box::new(with_sigma_floor(
            load_ia_tcnn(&w, isa)?,
            sigma_floor,
        )?))),
    }
}

/// `eval-trajectories --dataset lcas|dut`.
fn eval_dataset(mut args: Args, dataset: Dataset) -> Result<()> {
    if let Some(scene) = args.opt("scene") {
        return Err(CliError::Usage(format!(
            "--scene {scene:?} is for --dataset eth_ucy; {dataset} takes --split test|val"
        )));
    }
    refuse(
        &mut args,
        &["t-obs", "t-pred", "frame-step", "train-data"],
        "the L-CAS and DUT protocols are fixed (see help); this option is for --dataset \
         eth_ucy or trajnetpp",
    )?;
    let split_name = args.opt("split").unwrap_or_else(|| "test".into());
    let weights = args.opt("weights");
    let model_name = args.opt("model");
    let data = args.opt("data");
    let RunOptions {
        as_json,
        threads,
        isa,
        baseline: _,
        params,
        sigma_floor,
    } = RunOptions::parse(&mut args, model_name.as_deref())?;
    params.refuse_fit_on_eval(&format!(
        "{dataset} has a training split, and cv-k and cv-gauss are fitted on it"
    ))?;
    let split = split_option(&split_name, &[Split::Test, Split::Val])?;
    let p = dataset.protocol();
    let choice = dataset_model(weights, model_name, isa, sigma_floor)?;
    let data = shared_data_dir(data, dataset)?;
    let mut fit = None;
    let model = match &choice {
        DatasetModel::Net(net) => Model::IaTcnn(net),
        DatasetModel::Baseline(b) => {
            if params.needs_fit(*b) {
                let train = datasets::dataset_windows(dataset, &data, Split::Train)?;
                let label = format!("{dataset} train");
                let src = FitSource {
                    fit: trajectory::fit_cv(&train, p.t_pred, p.dt, &label)?,
                    label,
                };
                fit_note(&format!("{dataset} {split}"), *b, &src);
                fit = Some(src);
            }
            let cv = ConstantVelocity::new(p.t_pred, p.dt as f32)?;
            baseline_model(*b, cv, &params, fit.as_ref())?
        }
    };
    let label = format!("{dataset} {split}");
    let r = with_progress(&label, "windows", |progress| {
        datasets::evaluate_dataset(dataset, split, &data, model, threads, progress)
    })?;
    warn_unscored(&label, r.unscored_dropped);
    print_dataset_row(&r, fit.as_ref().map(|f| f.label.as_str()), None, as_json);
    Ok(())
}

/// `eval-trajectories --dataset trajnetpp --data FILE.ndjson`.
fn eval_trajnet(mut args: Args) -> Result<()> {
    if let Some(scene) = args.opt("scene") {
        return Err(CliError::Usage(format!(
            "--scene {scene:?} is for --dataset eth_ucy; trajnetpp evaluates every scene of --data FILE"
        )));
    }
    refuse(
        &mut args,
        &["split", "train-data"],
        "a TrajNet++ file is evaluated whole, with no split; fit cv-k / cv-gauss with \
         --cv-k K, --cv-sigma-a A or --fit-on-eval",
    )?;
    let Some(data) = args.opt("data") else {
        return Err(CliError::Usage(
            "--dataset trajnetpp needs --data FILE.ndjson (a TrajNet++ file)".into(),
        ));
    };
    let t_obs: usize = args.parsed("t-obs", TRAJNET_T_OBS)?;
    let t_pred: usize = args.parsed("t-pred", TRAJNET_T_PRED)?;
    if t_obs == 0 || t_pred == 0 {
        return Err(CliError::Usage(
            "--t-obs and --t-pred must be at least 1".into(),
        ));
    }
    let frame_step = frame_step_option(&mut args)?;
    let weights = args.opt("weights");
    let model_name = args.opt("model");
    let RunOptions {
        as_json,
        threads,
        isa,
        baseline,
        params,
        sigma_floor,
    } = RunOptions::parse(&mut args, model_name.as_deref())?;
    if baseline == Some(Baseline::CvGauss)
        && params.needs_fit(Baseline::CvGauss)
        && !params.fit_on_eval
    {
        return Err(CliError::Usage(
            "cv-gauss on a TrajNet++ file needs its sigma growth: --cv-sigma-a A (metres per \
             step, e.g. the a fitted on another data set's training split) or --fit-on-eval \
             (fit on this file itself, an optimistic figure)"
                .into(),
        ));
    }
    let choice = dataset_model(weights, model_name, isa, sigma_floor)?;
    let opts = TrajnetOptions {
        t_obs,
        t_pred,
        frame_step,
    };
    let file = Path::new(&data);
    let td = datasets::read_trajnet_windows(file, &opts)?;
    let name = file
        .file_name()
        .map_or(data.clone(), |n| n.to_string_lossy().into_owned());
    let steps: Vec<String> = td.frame_steps.iter().map(u64::to_string).collect();
    eprintln!(
        "{name}: {} windows ({} observed + {} predicted frames), {} fps, frame step {}",
        td.windows.len(),
        t_obs,
        t_pred,
        td.fps,
        steps.join("/")
    );
    if td.windows.is_empty() {
        return Err(Error::invalid(
            data,
            "no scene has a scored agent in its last t_obs + t_pred frames",
        )
        .into());
    }
    let mut fit = None;
    let model = match &choice {
        DatasetModel::Net(net) => Model::IaTcnn(net),
        DatasetModel::Baseline(b) => {
            if b.fitted() && params.fit_on_eval {
                let label = format!("{name} itself (--fit-on-eval)");
                let src = FitSource {
                    fit: trajectory::fit_cv(&td.windows, t_pred, td.dt(), &label)?,
                    label,
                };
                fit_note(&name, *b, &src);
                fit = Some(src);
            }
            let mut params = params;
            if *b == Baseline::CvK && params.k.is_none() && fit.is_none() {
                eprintln!(
                    "{name}: cv-k: no training split for a TrajNet++ file: k = 1 (= cv); give \
                     --cv-k K, or --fit-on-eval to choose k on this file itself"
                );
                params.k = Some(1);
            }
            let cv = ConstantVelocity::new(t_pred, td.dt() as f32)?;
            baseline_model(*b, cv, &params, fit.as_ref())?
        }
    };
    let spec = td.spec();
    let r = with_progress(&name, "windows", |progress| {
        trajectory::evaluate(&spec, &td.windows, model, threads, progress)
    })?;
    warn_unscored(&name, r.unscored_dropped);
    let extra = json!({
        "data": data,
        "fps": td.fps,
        "frame_steps": td.frame_steps,
        "t_obs": t_obs,
        "t_pred": t_pred,
    });
    print_dataset_row(
        &r,
        fit.as_ref().map(|f| f.label.as_str()),
        Some(extra),
        as_json,
    );
    Ok(())
}

/// Says on stderr how many scored agents the slots could not hold.
fn warn_unscored(label: &str, dropped: usize) {
    if dropped > 0 {
        eprintln!(
            "warning: {label}: {dropped} scored agents did not fit into N_max slots and are left out"
        );
    }
}

/// One data set row, as a header and a line of text or one JSON object
/// (with the fields of `extra` added).
fn print_dataset_row(
    r: &TrajectoryResult,
    fit_source: Option<&str>,
    extra: Option<Value>,
    as_json: bool,
) {
    if as_json {
        let mut doc = result_json(r, fit_source);
        doc["dataset"] = json!(r.evaluated.dataset());
        doc["split"] = json!(r.evaluated.part());
        if let (Some(h), Some(v)) = (r.heading_deg, r.speed_mps) {
            doc["heading_deg"] = json!(h);
            doc["speed_mps"] = json!(v);
        }
        if let Some(Value::Object(extra)) = extra {
            for (k, v) in extra {
                doc[k] = v;
            }
        }
        println!("{doc}");
        return;
    }
    let pose = match (r.heading_deg, r.speed_mps) {
        (Some(h), Some(v)) => format!(" {h:>10.2} {v:>10.3}"),
        _ => String::new(),
    };
    let pose_head = if pose.is_empty() {
        String::new()
    } else {
        format!(" {:>10} {:>10}", "head_deg", "speed_m/s")
    };
    println!(
        "{:<9} {:<6} {} {}{pose_head} fit",
        "dataset",
        "split",
        figures_header(),
        prob_header(),
    );
    println!(
        "{:<9} {:<6} {} {}{pose} {}",
        r.evaluated.dataset(),
        r.evaluated.part(),
        figures_cells(r),
        prob_cells(&r.prob),
        param_text(r.cv_k, r.cv_sigma_a)
    );
}
